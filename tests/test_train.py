"""The training stage: a sweep of ROM artifacts on the tiny dataset, shared POD bases, refusals."""

import numpy as np
import pytest

from conftest import ROOT, run_cli
from eelrom import stages

TINY = ROOT / "pipelines" / "tiny.yaml"


def test_sweep_makes_one_artifact_per_point_and_one_basis_per_trial_set(trained):
    plan, store = trained
    jobs = stages.stage_jobs(plan, "train")
    assert len(jobs["train"]) == 2 * 2 + 2 + 2 * 2  # lopinf 2x2, dmdc 2x1, era 2x2
    assert len(jobs["pod"]) == 2
    for j in jobs["train"]:
        rom = stages.load_rom(store.open(j.ref))
        assert rom.r == j.config["r"] and rom.m == 6 and rom.p == 40 and rom.dt == pytest.approx(0.01)
        assert rom.method == j.config["method"]


def test_stage_equals_a_direct_fit_on_the_centered_data(trained):
    from eelrom.rom import fit_dmdc, fit_era, fit_lopinf
    from eelrom.rom.basis import PODBasis

    plan, store = trained
    data = [stages.centered_trial(store.open(stages.trial_job(plan, t).ref)) for t in (40, 17)]
    xs, us, ys = ([d[k] for d in data] for k in ("states", "inputs", "outputs"))
    assert np.allclose(ys[0][:, 0], 0) and np.allclose(xs[0][:, 0], 0)  # centered about the neutral state
    pod = store.open(stages.pod_job(plan, [40]).ref)  # DMDc runs in the coordinates of the streamed POD
    basis = PODBasis(pod.load("vectors"), pod.load("values"))
    direct = {"lopinf": fit_lopinf(xs, us, ys, dt=0.01, r=4),
              "dmdc": fit_dmdc(xs[:1], us[:1], ys[:1], r=4, basis=basis, dt=0.01),
              "era": fit_era(us, ys, r=4, dt=0.01)}
    for j in stages.train_jobs(plan)[1]:
        want = {"lopinf": [40, 17], "dmdc": [40], "era": [40, 17]}[j.config["method"]]
        if j.config["r"] != 4 or j.config["trials"] != want:
            continue
        rom, ref = stages.load_rom(store.open(j.ref)), direct[j.config["method"]]
        for name in "ABCD":
            assert np.allclose(getattr(rom, name), getattr(ref, name), rtol=1e-6, atol=1e-9), (j.config, name)
        y_stage, y_ref = rom.simulate(us[0]), ref.simulate(us[0])
        assert np.allclose(y_stage, y_ref, rtol=1e-6, atol=1e-9 * np.abs(y_ref).max())


def test_lopinf_rom_has_spd_operators(trained):
    plan, store = trained
    j = next(j for j in stages.train_jobs(plan)[1] if j.config["method"] == "lopinf")
    art = store.open(j.ref)
    assert art.attrs["rom"]["optimality_residual"] < 1e-6
    rom = stages.load_rom(art)
    assert np.abs(np.linalg.eigvals(rom.A)).max() <= 1 + 1e-9  # non-expanding


@pytest.mark.parametrize("args, fragment, code", [
    (["--method", "lopinf", "--r", "5"], "even r", 2),
    (["--method", "era", "--r", "4", "--trials", "12"], "not in the dataset", 1),
    (["--method", "dmdc", "--r", "400", "--trials", "40"], "exceeds", 1),
    (["--method", "era", "--r", "200", "--trials", "40"], "exceeds", 1),
    (["--method", "pca"], "not one of", 2),
])
def test_impossible_requests_are_refused_before_work(tmp_path, args, fragment, code):
    r = run_cli("train", "--config", str(TINY), "--store", str(tmp_path / "s"), *args)
    assert r.returncode == code, r.stderr
    assert fragment in r.stderr and "Traceback" not in r.stderr
    assert not (tmp_path / "s" / "train").exists()


def test_train_without_dataset_names_the_command(tmp_path):
    r = run_cli("train", "--config", str(TINY), "--store", str(tmp_path / "s"), "--quiet")
    assert r.returncode == 1 and "eelrom simulate" in r.stderr
