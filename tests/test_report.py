"""The report and the whole pipeline on the tiny plan, through the real CLI."""

import re

from conftest import ROOT, run_cli

PNG = b"\x89PNG\r\n\x1a\n"
GIF = b"GIF8"


def test_tiny_plan_runs_every_stage_and_builds_the_report(tmp_path):
    store, out = tmp_path / "store", tmp_path / "report"
    r = run_cli("run", str(ROOT / "pipelines" / "tiny.yaml"), "--store", str(store), "--out", str(out), "--quiet",
                "--executor", "sequential")
    assert r.returncode == 0, r.stderr
    index = out / "index.html"
    page = index.read_text()
    for title in ("Paper vs eelrom", "The testbench mesh", "Dataset trials", "Estimation error", "Control: equal",
                  "Control: posterior", "Control: r_sweep", "experiments compared"):
        assert title in page, title
    images = re.findall(r'src="(figures/[^"]+)"', page)
    assert len(images) >= 8
    for rel in images:
        data = (out / rel).read_bytes()
        assert data.startswith(PNG) or data.startswith(GIF), rel
    assert sum(i.endswith(".gif") for i in images) == 1
    assert "figures/r_sweep_sweep_r.png" in images and "figures/control_experiments.png" in images
    # a rerun skips everything and rebuilds the same report
    again = run_cli("run", str(ROOT / "pipelines" / "tiny.yaml"), "--store", str(store), "--out", str(out),
                    "--executor", "sequential")
    assert again.returncode == 0
    summaries = [line for line in again.stdout.splitlines() if "computed" in line]
    assert summaries and all(": 0 computed" in line for line in summaries), again.stdout
    status = run_cli("status", str(ROOT / "pipelines" / "tiny.yaml"), "--store", str(store))
    assert "0 partial, 0 missing" in status.stdout
