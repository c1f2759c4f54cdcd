"""The estimate stage on the tiny dataset: the table has the expected rows and agrees with the laws."""

import numpy as np

from eelrom import stages
from eelrom.estimation import closed_loop, luenberger_gain, open_loop, relative_error
from eelrom.parallel import Executor


def test_estimate_table_has_a_row_per_rom_law_and_test_trial(trained):
    plan, store = trained
    with Executor(quiet=True) as ex:
        stages.run_stage("estimate", plan, store, ex, quiet=True)
    rows = stages.estimation_rows(plan, store)
    expected = sum(2 * (3 - len(j.config["trials"])) for j in stages.train_jobs(plan)[1])
    assert len(rows) == expected
    assert all(r["test_trial"] not in r["trials"] for r in rows)
    assert {r["law"] for r in rows} == {"open", "closed"}
    # trials 40, 17 and 36 drive the three segments alike (phases 0/120/240): no test input leaves the span
    assert max(r["input_outside"] for r in rows) < 1e-8
    assert stages.estimation_summary(rows, inputs="outside") == []
    assert stages.estimation_summary(rows, inputs="inside") == stages.estimation_summary(rows)
    summary = stages.estimation_summary(rows)
    assert {(s["method"], s["n_trials"]) for s in summary} >= {("lopinf", 1), ("lopinf", 2), ("dmdc", 1), ("era", 1)}
    # one row recomputed by hand from the laws
    row = next(r for r in rows if r["method"] == "lopinf" and r["r"] == 4 and r["law"] == "closed")
    rom_job = next(j for j in stages.train_jobs(plan)[1]
                   if j.config["method"] == "lopinf" and j.config["r"] == 4 and j.config["trials"] == row["trials"])
    rom = stages.load_rom(store.open(rom_job.ref))
    d = stages.centered_trial(store.open(stages.trial_job(plan, row["test_trial"]).ref), states=False)
    est = closed_loop(rom, d["inputs"], d["outputs"], luenberger_gain(rom))
    assert np.isclose(relative_error(d["outputs"], est), row["e_y"], rtol=1e-10)
    # the whole study as one table artifact, opened by xarray
    import xarray as xr

    table_job = stages.stage_jobs(plan, "estimate")["estimate_table"][0]
    ds = xr.open_zarr(store.path(table_job.ref), consolidated=False)
    assert ds.sizes["row"] == len(rows) and set(ds["law"].values) == {"open", "closed"}
    assert np.allclose(np.sort(ds["e_y"].values), np.sort([r["e_y"] for r in rows]), equal_nan=True)
    assert ds["input_outside"].shape == ds["e_y"].shape
    open_row = next(r for r in rows if r["key"] == row["key"] and r["law"] == "open" and r["test_trial"] == row["test_trial"])
    assert np.isclose(relative_error(d["outputs"], open_loop(rom, d["inputs"])), open_row["e_y"], rtol=1e-10)


def test_a_rom_from_another_dataset_is_refused(trained, tmp_path):
    import pytest

    from conftest import ROOT, TRAIN_SETS
    from eelrom.config import load_plan
    from eelrom.errors import EelromError
    from eelrom.store import ArtifactStore

    plan, store = trained
    other = load_plan(ROOT / "pipelines" / "tiny.yaml", TRAIN_SETS + ["simulate.integrator.rayleigh_mass=0.2",
                                                                     "train.lopinf.r=[2]", "train.lopinf.trial_sets=[[40]]"])
    with Executor(quiet=True) as ex:
        stages.run_stage("simulate", other, store, ex, quiet=True)
        stages.run_stage("train", other, store, ex, quiet=True)
    foreign = next(j for j in stages.train_jobs(other)[1] if j.config["method"] == "lopinf")
    job = stages.estimate_jobs(plan, stages.train_jobs(plan)[1])[0]
    bad = stages.Job(job.ref.__class__("estimate", "foreign0000000000", "eelrom estimate"), job.config,
                     {**job.upstream, "rom": foreign.ref})
    with pytest.raises(EelromError, match="another dataset"):
        stages.execute_job(str(store.root), bad, force=False)
    assert not ArtifactStore(store.root).exists(bad.ref)


def test_a_growing_schedule_keeps_its_trials_one_dataset():
    """Scheduled trials are keyed by their own entry, so trials simulated before a schedule grew
    belong to the dataset of those simulated after; any other simulate setting separates them."""
    from types import SimpleNamespace

    from eelrom.stages.train_estimate import _dataset_identity

    def trial(n, schedule, steps=400):
        cfg = {"steps": steps, "trial": n, "trials": {"amplitude_high": "auto", "schedule": schedule}}
        return SimpleNamespace(config=cfg, attrs={"upstream": {"mesh": "m0"}})

    a, b = [{"frequency": 1.0}], [{"frequency": 1.0}, {"frequency": 4.0}]
    assert _dataset_identity(trial(1, a)) == _dataset_identity(trial(2, b))
    assert _dataset_identity(trial(1, a)) != _dataset_identity(trial(2, b, steps=300))
