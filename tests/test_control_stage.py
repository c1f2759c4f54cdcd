"""The control stage on the tiny dataset: closed loops with the full-order robot, all reference kinds."""

import numpy as np
import pytest

from conftest import ROOT
from eelrom import stages
from eelrom.config import load_plan
from eelrom.parallel import Executor

TINY = ROOT / "pipelines" / "tiny.yaml"


@pytest.mark.parametrize("kind, extra", [
    ("feasible", []),
    ("bio", ["control.bio.alpha=[3.5]", "control.bio.frequency=[1.0]", "control.bio.wavenumber=[1.5]"]),
    ("physical", ["control.physical.wavenumber=[1.0]", "control.physical.profile=[PF]"]),
])
def test_control_runs_and_scores(trained, kind, extra):
    plan0, store = trained
    plan = load_plan(TINY, ["simulate.steps=40", "simulate.run_trials=[40,17,36]", f"control.reference={kind}",
                            "control.steps=30", "control.horizon=8", *extra])
    with Executor(quiet=True) as ex:
        stages.run_stage("control", plan, store, ex, quiet=True)
    runs = stages.stage_jobs(plan, "control")["control"]
    assert len(runs) == 1
    art = store.open(runs[0].ref)
    y, ref, u = art.load("outputs"), art.load("reference"), art.load("inputs")
    assert y.shape == (40, 31) and ref.shape == (40, 31) and u.shape == (6, 30)
    assert np.abs(u).max() <= art.attrs["u_max"] + 1e-12
    assert np.array_equal(u[1::2], -u[0::2])
    assert np.isfinite(art.attrs["e_r"]) and len(art.attrs["e_rms_point"]) == 20
    assert art.attrs["synthetic_reference"] == (kind == "physical")
    assert art.load("status").all() and art.attrs["failures"] == 0
    if kind == "feasible":
        assert np.allclose(y[:, 0], 0)  # from rest, centered
