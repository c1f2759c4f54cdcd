"""The docs match the code: the README's library example runs, its links resolve, and nothing in the
repository refers to a file outside it."""

import re
import subprocess

import numpy as np

from conftest import ROOT


def test_the_readme_library_example_runs_and_plans_within_the_bound():
    text = (ROOT / "README.md").read_text()
    (code,) = re.findall(r"```python\n(.*?)```", text, re.S)
    scope: dict = {}
    exec(compile(code, "README.md", "exec"), scope)
    plan = scope["plan"]
    assert plan.shape == (2, 50) and np.abs(plan).max() <= 1.0 + 1e-12
    assert np.allclose(scope["rom"].simulate(scope["u"]), scope["y"], atol=1e-8)  # ERA recovers the plant
    assert scope["u_0"].shape == (2,) and np.abs(scope["u_0"]).max() <= 1.0 + 1e-12
    log = scope["log"]
    assert log.outputs.shape == (4, 41) and np.isfinite(log.outputs).all() and log.inputs.shape == (2, 40)
    assert not np.array_equal(log.measurements, log.outputs)  # the rig's noise and nothing else


def test_links_in_the_readme_and_docs_resolve():
    for page in [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]:
        for target in re.findall(r"\]\(([^)#]+)\)", page.read_text()):
            if "://" not in target:
                assert (page.parent / target).exists(), f"{page.name} links to missing {target}"


def test_nothing_refers_to_a_file_outside_the_repository():
    outside = ("DESIGN" + ".md", "../" + "shared")  # spelt apart so that this file does not match itself
    files = subprocess.run(["git", "ls-files"], cwd=ROOT, capture_output=True, text=True, check=True).stdout.split()
    for name in files:
        path = ROOT / name
        if path.suffix in {".py", ".md", ".yaml", ".toml", ".cfg", ""} and path.is_file():
            text = path.read_text(errors="ignore")
            assert not any(word in text for word in outside), name


def test_the_robot_file_page_shows_the_finger_example_as_it_is():
    import yaml

    text = (ROOT / "docs" / "robot-file.md").read_text()
    blocks = [b.split("```", 1)[0] for b in text.split("```yaml\n")[1:]]
    shown = next(yaml.safe_load(b) for b in blocks if b.startswith("name: finger"))
    assert shown == yaml.safe_load((ROOT / "examples" / "finger" / "robot.yaml").read_text())


def test_the_api_reference_builds_without_warnings(tmp_path):
    """docs/api: every module's docstrings through Sphinx autodoc and numpydoc, warnings as errors."""
    import shutil
    import sys

    src = tmp_path / "api"
    shutil.copytree(ROOT / "docs" / "api", src, ignore=shutil.ignore_patterns("generated", "_build"))
    r = subprocess.run([sys.executable, "-m", "sphinx", "-q", "-W", "-b", "html", str(src), str(tmp_path / "html")],
                       capture_output=True, text=True, timeout=900)
    assert r.returncode == 0, r.stderr[-3000:]
    pages = {p.name for p in (tmp_path / "html" / "generated").glob("*.html")}
    assert {"eelrom.control.mpc.html", "eelrom.rom.lopinf.html", "eelrom.robot_file.html"} <= pages


LIBRARY = ("eelrom.rom", "eelrom.estimation", "eelrom.control", "eelrom.robot.params")


def _library_callables():
    """(name, object) of every public function and method the library packages export."""
    import importlib
    import inspect

    for pkg in LIBRARY:
        mod = importlib.import_module(pkg)
        for name in getattr(mod, "__all__", [n for n in vars(mod) if not n.startswith("_")]):
            obj = getattr(mod, name)
            if inspect.isfunction(obj):
                yield f"{pkg}.{name}", obj
            elif inspect.isclass(obj) and obj.__module__.startswith("eelrom"):
                yield f"{pkg}.{name}", obj
                for attr, member in vars(obj).items():
                    if not attr.startswith("_") and (inspect.isfunction(member) or isinstance(member, property)):
                        yield f"{pkg}.{name}.{attr}", member


def test_every_library_function_has_returns_and_an_example_that_runs():
    """The library API (the packages' ``__all__``): each function and method documents what it returns
    and shows one example; the examples run as doctests."""
    import doctest
    import inspect

    flags = doctest.ELLIPSIS | doctest.NORMALIZE_WHITESPACE
    missing, finder, runner = [], doctest.DocTestFinder(recurse=False), doctest.DocTestRunner(optionflags=flags)
    for qual, obj in _library_callables():
        doc = inspect.getdoc(obj.fget if isinstance(obj, property) else obj) or ""
        fn = obj.fget if isinstance(obj, property) else obj
        returns_something = inspect.signature(fn).return_annotation not in (None, "None")
        if not isinstance(obj, property) and inspect.isfunction(fn) and returns_something and "Returns\n-------" not in doc:
            missing.append(f"{qual}: no Returns section")
        if not isinstance(obj, property) and ">>>" not in doc:
            missing.append(f"{qual}: no example")
        for test in finder.find(fn, qual, globs={**vars(inspect.getmodule(fn)), "np": np}):
            runner.run(test)
    assert not missing, "\n".join(missing)
    assert runner.failures == 0 and runner.tries > 0
