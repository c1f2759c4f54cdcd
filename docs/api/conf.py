"""Sphinx configuration of eelrom's API reference: ``sphinx-build -W -b html docs/api OUT``."""

project = "eelrom"
extensions = ["sphinx.ext.autodoc", "sphinx.ext.autosummary", "numpydoc"]
autosummary_generate = True
autosummary_imported_members = False
autodoc_default_options = {"members": True, "undoc-members": False, "ignore-module-all": True}
numpydoc_show_class_members = False
numpydoc_validation_checks = set()
html_theme = "alabaster"
exclude_patterns = ["_build"]
