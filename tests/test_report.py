"""The report and the whole pipeline on the tiny plan, through the real CLI."""

import os
import re
import socket

import numpy as np
import pytest
from conftest import ROOT, run_cli

PNG = b"\x89PNG\r\n\x1a\n"
GIF = b"GIF8"


@pytest.fixture(scope="module")
def tiny_run(tmp_path_factory):
    """The tiny plan run once through the CLI: (store, report directory)."""
    tmp = tmp_path_factory.mktemp("tiny")
    store, out = tmp / "store", tmp / "report"
    r = run_cli("run", str(ROOT / "pipelines" / "tiny.yaml"), "--store", str(store), "--out", str(out), "--quiet",
                "--executor", "sequential")
    assert r.returncode == 0, r.stderr
    return store, out


def test_tiny_plan_runs_every_stage_and_builds_the_report(tiny_run):
    store, out = tiny_run
    index = out / "index.html"
    page = index.read_text()
    for title in ("Paper vs eelrom", "The testbench mesh", "Dataset trials", "Estimation error", "Control: equal",
                  "Control: posterior", "Control: r_sweep", "experiments compared"):
        assert title in page, title
    assert re.search(r"quality \(minSICN\) min [0-9.e-]+, mean 0\.[0-9]{3}, [0-9]+ tetrahedra below 0\.1", page)
    images = re.findall(r'src="(figures/[^"]+)"', page)
    assert len(images) >= 8
    for rel in images:
        data = (out / rel).read_bytes()
        assert data.startswith(PNG) or data.startswith(GIF), rel
    assert sum(i.endswith(".gif") for i in images) == 1
    svgs = re.findall(r'<a href="(figures/[^"]+\.svg)">', page)  # the line plots also as SVG
    assert "figures/estimation.svg" in svgs and "figures/mesh.svg" not in svgs
    for rel in svgs:
        assert b"<svg" in (out / rel).read_bytes()[:1000], rel
    assert "figures/r_sweep_sweep_r.png" in images and "figures/control_experiments.png" in images
    # tiny's trials 40 and 17 drive all segments alike: every test input lies in the training span
    assert "Estimation error by input coverage" in page and "figures/estimation_inside.png" in images
    assert "figures/estimation_outside.png" not in images and "0 of " in page
    assert "<th>reference input outside training span</th>" in page and "<td>0%</td>" in page
    # the compute section counts the artifacts on disk and names this machine
    n_trials = sum(1 for d in (store / "simulate").iterdir() if not d.name.startswith("."))
    assert n_trials >= 2 and f"<td>simulate</td><td>{n_trials} of {n_trials}</td>" in page
    assert f"Made on: {socket.gethostname()} ({os.cpu_count()} CPUs" in page
    # a rerun skips everything and rebuilds the same report
    again = run_cli("run", str(ROOT / "pipelines" / "tiny.yaml"), "--store", str(store), "--out", str(out),
                    "--executor", "sequential")
    assert again.returncode == 0
    summaries = [line for line in again.stdout.splitlines() if "computed" in line]
    assert summaries and all(": 0 computed" in line for line in summaries), again.stdout
    status = run_cli("status", str(ROOT / "pipelines" / "tiny.yaml"), "--store", str(store))
    assert "0 partial, 0 missing" in status.stdout


def test_a_report_of_a_partly_run_plan_says_how_much_of_each_experiment_it_covers(tiny_run, tmp_path):
    store, out = tiny_run
    assert "1 of 1 planned runs complete" in (out / "index.html").read_text()
    wider = run_cli("report", "-c", str(ROOT / "pipelines" / "tiny.yaml"), "--set", "control.feasible_trials=[17,40]",
                    "--store", str(store), "--out", str(tmp_path / "partial"), "--quiet")
    assert wider.returncode == 0, wider.stderr
    page = (tmp_path / "partial" / "index.html").read_text()
    assert "1 of 2 planned runs complete (the figures and numbers cover these only)" in page


def test_the_markdown_page_gives_each_run_its_e_r_and_its_share_of_inputs_at_a_bound(tiny_run, tmp_path):
    from eelrom.config import load_plan
    from eelrom.control.metrics import bound_share
    from eelrom.stages.jobs import control_jobs
    from eelrom.store import ArtifactStore

    store, _ = tiny_run
    page = tmp_path / "results.md"
    r = run_cli("report", "-c", str(ROOT / "pipelines" / "tiny.yaml"), "--store", str(store), "--out",
                str(tmp_path / "report"), "--markdown", str(page), "--quiet")
    assert r.returncode == 0, r.stderr
    text = page.read_text()
    assert "| experiment | references | controller | runs complete | e_r mean ± std | inputs at ±u_max |" in text
    arts = ArtifactStore(store)
    runs = [arts.open(j.ref) for j in control_jobs(load_plan(ROOT / "pipelines" / "tiny.yaml"))[2]]
    runs = [a for a in runs if "inputs" in a]
    assert runs
    for a in runs:  # tiny's experiment has one run per controller: its row shows that run's numbers
        share = bound_share(a.load("inputs"), a.attrs["u_max"])
        assert 0.0 <= share <= 1.0
        assert f"| {a.attrs['e_r']:.3f} | {100 * share:.0f}% |" in text


def test_estimate_prints_e_y_inside_and_outside_the_training_span(tiny_run):
    store, _ = tiny_run
    r = run_cli("estimate", "-c", str(ROOT / "pipelines" / "tiny.yaml"), "--store", str(store), "--executor",
                "sequential")
    assert r.returncode == 0, r.stderr
    assert "inside (n)" in r.stdout and "outside (n)" in r.stdout
    # tiny's test trial 17 (or 40) drives all segments like the training trial: all inside, none outside
    assert re.search(r"lopinf\s+1\s+2\s+open\s+\S+ \+- \S+\s+\S+ \(1\)\s*$", r.stdout, re.M), r.stdout


def _browser():
    import shutil

    return next((shutil.which(b) for b in ("chromium", "chromium-browser", "google-chrome") if shutil.which(b)), None)


def test_report_renders_in_headless_chromium(tiny_run, tmp_path):
    """Where Chromium is installed, the page opened from disk renders with its figures (not blank)."""
    import subprocess

    from matplotlib.image import imread

    browser = _browser()
    if browser is None:
        pytest.skip("no Chromium installed; the report test above checks every linked figure instead")
    out = tiny_run[1]
    shot = tmp_path / "shot.png"
    # no background networking: on a machine without internet its refused connections slow the start
    subprocess.run([browser, "--headless", "--no-sandbox", "--disable-gpu", "--hide-scrollbars", "--no-first-run",
                    "--disable-background-networking", "--disable-component-update", "--disable-sync",
                    f"--user-data-dir={tmp_path / 'profile'}", f"--screenshot={shot}", "--window-size=1200,4000", "--virtual-time-budget=5000",
                    (out / "index.html").as_uri()], check=True, capture_output=True, timeout=120)
    pixels = imread(shot)[..., :3]
    ink = (pixels < 0.9).any(axis=-1).mean()  # share of non-white pixels
    colored = (pixels.max(axis=-1) - pixels.min(axis=-1) > 0.2).mean()  # figures bring color; text is grey
    assert ink > 0.02 and colored > 0.005, (ink, colored)


def test_paper_numbers_come_from_the_runs_they_are_about(tmp_path):
    """Rows 0-2 and 5 of the paper-vs-eelrom table select runs by controller, reference and weighting over all
    experiments, each run once, and say when only part of the planned runs is complete."""

    from eelrom.report.build import PAPER, _paper_control_numbers
    from eelrom.stages import Job
    from eelrom.store import ArtifactRef, ArtifactStore

    store = ArtifactStore(tmp_path)
    jobs = []

    def run(method, r, trials, ref, e_r, weighting="equal", done=True, head=0.0, tail=0.0):
        cfg = {"controller": {"method": method, "r": r, "trials": trials},
               "reference": {"kind": "feasible", "trial": ref}, "mpc": {"weighting": weighting}}
        job = Job(ArtifactRef("control", f"k{len(jobs)}"), cfg)
        jobs.append(job)
        if done:
            with store.writer(job.ref, config=cfg) as w:
                w.attrs.update({"e_r": e_r, "e_r_point": [head] + [0.5] * 18 + [tail],
                                "controller": cfg["controller"]})

    run("lopinf", 18, [40], 4, 0.4)
    run("lopinf", 18, [40, 17, 36], 4, 0.6)
    run("lopinf", 18, [40, 17, 36], 4, 0.6)  # the same run planned by a second experiment: counted once
    jobs[-1] = jobs[-2]
    run("lopinf", 18, [40, 17, 36], 6, 9.9, weighting="posterior")  # other weighting: not selected
    run("lopinf", 10, [40], 6, 9.9)  # other r: not selected
    run("dmdc", 18, [40], 4, 1.1)
    run("dmdc", 18, [40], 6, 0.0, done=False)  # planned, not complete
    run("dmdc", 18, [40, 17], 4, 9.9)  # two training trials: not in the 1-trial row
    run("era", 18, [40], 4, 0.9)
    run("lopinf", 18, [40, 17, 36, 5], 4, 0.02)  # a training set beyond the paper's: not in its rows
    run("lopinf", 18, [40, 17, 36, 5], 6, 0.04)
    run("lopinf", 18, [40, 17, 36], 17, 0.3, head=0.7, tail=0.2)  # training-trial references
    run("lopinf", 18, [40, 17, 36], 36, 0.3, head=0.5, tail=0.4)
    out = _paper_control_numbers(store, jobs)
    assert out[PAPER[0][0]] == f"0.50 +- {np.std([0.4, 0.6]):.2f} (2 runs, 1/3 training trials)"
    assert out[PAPER[1][0]] == "dmdc 1.10 (1 of 2 runs), era 0.90 (1 run)"
    assert out[PAPER[2][0]] == "0.60 / 0.30 (2 runs)"
    assert out[PAPER[5][0]] == "0.030 +- 0.010 (2 runs, trials 40/17/36/5)"


def test_centerline_snapshots_span_the_reference_cycle(tiny_run):
    """The overlay's instants cover one period of the reference (equally spaced over a run of whole
    periods they would all show the same phase): the period comes from the trial's own frequency."""
    from eelrom import stages
    from eelrom.config import load_plan
    from eelrom.report.build import _reference_frequency
    from eelrom.fem.trials import trial_parameters
    from eelrom.store import ArtifactStore

    store = ArtifactStore(tiny_run[0])
    plan = load_plan(ROOT / "pipelines" / "tiny.yaml")
    runs = [store.open(j.ref) for _, jobs in stages.control_experiments(plan) for j in jobs if store.exists(j.ref)]
    feasible = [a for a in runs if a.attrs["reference_spec"]["kind"] == "feasible"]
    assert feasible
    for a in feasible:
        expected, _ = trial_parameters(a.attrs["reference_spec"]["trial"], plan.simulate.trials.params())
        assert _reference_frequency(store, a) == pytest.approx(expected)
    assert _reference_frequency(store, _Fake({"kind": "bio", "frequency": 0.5})) == 0.5
    assert _reference_frequency(store, _Fake({"kind": "markers", "path": "x.csv"})) is None


class _Fake:
    def __init__(self, spec):
        self.attrs = {"reference_spec": spec, "upstream": {}}


def test_gait_heat_maps_span_the_planned_grid(tmp_path, monkeypatch):
    """A partly run bio experiment's map has a cell for every planned gait; the ones not run are empty."""

    from eelrom.report import build
    from eelrom.stages import Job
    from eelrom.store import ArtifactRef

    ctrl = {"method": "era", "r": 10, "trials": [40]}

    def spec(f, a, k):
        return {"kind": "bio", "frequency": f, "alpha": a, "wavenumber": k}

    planned = [Job(ArtifactRef("control", f"k{i}"), {"controller": ctrl, "reference": spec(f, a, k)})
               for i, (f, a, k) in enumerate([(0.5, 1.0, 0.5), (0.5, 1.0, 1.0), (1.0, 3.5, 0.5), (1.0, 3.5, 1.0)])]

    class Run:
        attrs = {"controller": ctrl, "reference_spec": spec(0.5, 1.0, 1.0), "e_r": 0.8}

    seen = {}
    monkeypatch.setattr(build.fg, "heatmap_figure", lambda mat, rows, cols, title, path: seen.update(
        mat=mat, rows=rows, cols=cols))
    assert build._grid_maps([Run()], planned, tmp_path, ("frequency", "alpha"), "wavenumber", "bio") == ["bio_map_0.png"]
    assert seen["rows"] == ["frequency=0.5, alpha=1.0", "frequency=1.0, alpha=3.5"]
    assert seen["cols"] == ["wavenumber=0.5", "wavenumber=1.0"]
    assert seen["mat"][0, 1] == 0.8 and np.isnan(seen["mat"]).sum() == 3


def test_centerline_z_amplification_keeps_the_reference_within_half_the_body():
    from eelrom.report.figures import z_exaggeration

    neutral = np.zeros(40)
    neutral[0::2] = np.linspace(0.0, -1117.0, 20)
    ref = np.zeros((40, 5))
    for z, factor in ((84.0, 5.0), (200.0, 2.0), (800.0, 1.0)):  # a trial, a larger one, a physical-robot reference
        ref[-1, 2] = -z
        assert z_exaggeration(neutral, ref) == factor
        assert factor == 1.0 or factor * z <= 0.5 * 1117.0


def test_centerline_plane_draws_the_tracked_coordinate_against_the_body_axis():
    from types import SimpleNamespace

    from eelrom.report.build import centerline_plane
    from eelrom.report.figures import EEL

    along_y = SimpleNamespace(output_axes=np.array([0, 1, 2]),
                              output_points=np.c_[np.zeros(5), np.linspace(0, 80, 5), np.ones(5)])
    p = centerline_plane(along_y, "z")
    assert (p.along, p.across, p.n, p.names) == (1, 2, 3, ("y", "z"))
    neutral = np.ravel(along_y.output_points)
    y = np.zeros((15, 2))
    y[2::3, 1] = 3.0  # every point 3 mm up at the second instant
    x, z = p.split(neutral, y)
    assert np.allclose(x[:, 0], np.linspace(0, 80, 5)) and np.allclose(z[:, 1], 3.0) and p.length(neutral) == 80
    only_z = SimpleNamespace(output_axes=np.array([2]), output_points=along_y.output_points)
    q = centerline_plane(only_z, "z")
    assert (q.along, q.across, q.n) == (None, 0, 1)
    assert np.allclose(q.split(np.ones(5), np.ones((5, 1)))[0][:, 0], np.arange(5))
    eel = SimpleNamespace(output_axes=np.array([0, 2]), output_points=np.c_[np.linspace(0, -1117, 20),
                                                                             np.zeros(20), np.zeros(20)])
    assert centerline_plane(eel, "z") == EEL
