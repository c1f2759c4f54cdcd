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
