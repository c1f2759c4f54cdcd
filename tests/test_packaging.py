"""The wheel holds what a pip-installed eelrom needs besides its code: the bundled plans, the stage
configs and the examples' plans and robot files, which `eelrom example` writes out."""

import subprocess
import sys
import zipfile

from conftest import ROOT


def test_the_wheel_bundles_the_configs_plans_and_examples(tmp_path):
    r = subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", "--quiet", "-w", str(tmp_path), str(ROOT)],
                       capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr[-2000:]
    (wheel,) = tmp_path.glob("eelrom-*.whl")
    names = set(zipfile.ZipFile(wheel).namelist())
    for kind in ("configs", "pipelines", "examples"):
        for path in (ROOT / kind).rglob("*.yaml"):
            assert f"eelrom/_bundled/{kind}/{path.relative_to(ROOT / kind).as_posix()}" in names, path
    assert "eelrom/_bundled/examples/finger/robot.yaml" in names
