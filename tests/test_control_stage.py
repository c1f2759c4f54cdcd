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
def test_control_runs_and_scores(trained, kind, extra, monkeypatch):
    from eelrom.store import ArtifactWriter

    plan0, store = trained
    plan = load_plan(TINY, ["simulate.steps=40", "simulate.run_trials=[40,17,36]", f"control.reference={kind}",
                            "control.experiments=[]", "control.steps=30", "control.horizon=8", "control.check_threshold=null",
                            *extra])
    recorded = []
    monkeypatch.setattr(ArtifactWriter, "progress", lambda self, done, total: recorded.append((done, total)))
    with Executor(quiet=True) as ex:
        stages.run_stage("control", plan, store, ex, quiet=True)
    assert recorded == [(20, 30)], "the loop records its progress every 20 steps while it runs"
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


def test_experiments_share_identical_runs_and_differ_where_their_settings_do():
    from eelrom.config import ConfigError

    plan = load_plan(TINY, ["control.experiments=[{name: a}, {name: b}, {name: c, weighting: posterior},"
                            " {name: d, controllers: [{method: dmdc, r: 2, trials: [40]}]}]"])
    exps = stages.control_experiments(plan)
    assert [n for n, _ in exps] == ["a", "b", "c", "d"]
    keys = [{j.ref.key for j in runs} for _, runs in exps]
    assert keys[0] == keys[1] and not keys[0] & keys[2] and not keys[0] & keys[3]
    pods, roms, runs, _ = stages.control_jobs(plan)
    assert len(runs) == 3 and len(roms) == 2
    assert exps[2][1][0].config["mpc"]["weighting"] == "posterior"
    with pytest.raises(ConfigError, match="unique"):
        load_plan(TINY, ["control.experiments=[{name: a}, {name: a}]"])
    # the paper plan's sweeps: r in {2, 10, 18} on trial 40, 1/2/3 trials at r = 18, equal vs posterior
    paper = dict(stages.control_experiments(load_plan(ROOT / "pipelines" / "paper.yaml")))
    assert {(j.config["controller"]["method"], j.config["controller"]["r"]) for j in paper["r_sweep"]} == {
        (m, r) for m in ("era", "dmdc", "lopinf") for r in (2, 10, 18)}
    assert len(paper["best_feasible"]) == 3 * 8 and len(paper["physical"]) == 3 * 20
    # bio: the study's grid (alpha 3.5, 6 gaits) inside the paper's (alpha 1 and 3.5, 12 gaits), made once
    assert len(paper["bio"]) == 3 * 6 and len(paper["bio_paper_grid"]) == 3 * 12
    assert {j.ref.key for j in paper["bio"]} < {j.ref.key for j in paper["bio_paper_grid"]}
    assert {j.config["reference"]["alpha"] for j in paper["bio"]} == {3.5}
    # Fig. 5d.i: the best-case controllers on their training trials; beyond the paper: trial 5 added
    assert {j.config["reference"]["trial"] for j in paper["best_training"]} == {40, 17, 36}
    assert len(paper["best_training"]) == 9 and len(paper["span_completed"]) == 8
    assert {tuple(j.config["controller"]["trials"]) for j in paper["span_completed"]} == {(40, 17, 36, 5)}
    # the robot as built: 17 robots x 3 controllers x 8 references, the nominal ones best_feasible's runs,
    # and the physical references on the rig
    assert len(paper["robustness"]) == 17 * 3 * 8 and len(paper["rig_physical"]) == 3 * 20
    nominal = {j.ref.key for j in paper["robustness"] if "plant" not in j.config}
    assert nominal == {j.ref.key for j in paper["best_feasible"]}
    all_runs = stages.control_jobs(load_plan(ROOT / "pipelines" / "paper.yaml"))[2]
    assert len(all_runs) == 241 + 16 * 3 * 8 + 60 and len({j.ref.key for j in all_runs}) == len(all_runs)
    # interleaved: the first nine runs start every experiment (r_sweep and data_sweep begin with runs of
    # best_feasible, which come first and are not repeated)
    first = {name for name, jobs in paper.items() for j in jobs if j.ref.key in {r.ref.key for r in all_runs[:9]}}
    assert {"bio", "bio_paper_grid", "physical", "posterior_weighting", "best_training", "span_completed"} <= first
    # within an experiment, the controllers take each reference in turn: the physical experiment's first
    # three runs are its three controllers on its first reference
    phys = [j for j in all_runs if j.config["reference"]["kind"] == "physical" and "plant" not in j.config]
    assert len(phys) == len(paper["physical"]) == 60
    assert len({str(j.config["reference"]) for j in phys[:3]}) == 1
    assert {j.config["controller"]["method"] for j in phys[:3]} == {"era", "dmdc", "lopinf"}
    # the same study on the quick mesh: every setting but the mesh's is the paper plan's
    paper_plan, paper_quick = (load_plan(ROOT / "pipelines" / f) for f in ("paper.yaml", "paper-quick.yaml"))
    for section in ("execution", "simulate", "train", "estimate", "control"):
        assert getattr(paper_quick, section) == getattr(paper_plan, section), section
    assert paper_quick.mesh == load_plan(ROOT / "pipelines" / "quick.yaml").mesh != paper_plan.mesh
    # the span plan: both training sets on the eight feasible references, nothing from ERA
    span = load_plan(ROOT / "pipelines" / "span.yaml")
    assert len(stages.control_jobs(span)[2]) == 16
    assert not [j for j in stages.train_jobs(span)[1] if j.config["method"] == "era"]


def test_output_weights_weigh_z_only_posterior_points_and_not_the_clamped_head():
    from eelrom.stages.control_runs import control_weights

    from eelrom.config import ControlConfig

    cfg = ControlConfig(weighting="equal", output_weight=0.6, posterior_weight=1.2)
    w = control_weights(cfg, "feasible", 40)
    assert np.array_equal(w[0::2], np.zeros(20)) and np.array_equal(w[1::2], np.full(20, 0.6))
    post = control_weights(cfg.model_copy(update={"weighting": "posterior"}), "bio", 40)
    assert np.array_equal(post[1::2], np.r_[np.zeros(10), np.full(10, 1.2)]) and not post[0::2].any()
    phys = control_weights(cfg, "physical", 40)
    assert np.array_equal(phys[1::2], np.r_[0.0, 0.0, np.full(18, 0.6)])


def test_feasible_loop_applies_the_mpcs_plans_from_the_observers_estimates(trained):
    """The best-case LOpInf controller of the tiny plan on a reference from its own training trial, as the
    study designs it (its observer, its weights, no disturbance model) in the paper's loop timing.
    The study's weights act on inputs where A_H = 0.08, so for the tiny plan (A_H = 10 kPa) they are scaled by
    (0.08 / 10)^2. Each recorded estimate follows the observer's recursion on the recorded outputs, and
    each applied input is the first input the MPC plans from it, both recomputed; the loop does
    better than the do-nothing policy (e_r = 1 exactly, which a controller that outputs zeros scores)."""
    from eelrom.stages.control_runs import control_problem

    plan0, store = trained
    plan = load_plan(TINY, ["simulate.steps=40", "simulate.run_trials=[40,17,36]", "control.experiments=[]",
                            "control.steps=30", "control.horizon=8", "control.observer=luenberger",
                            "control.observer_timing=predictor",
                            "control.weights=study", "control.back_off=false", "control.guard_window=0"])
    with Executor(quiet=True) as ex:
        stages.run_stage("control", plan, store, ex, quiet=True)
    job = stages.stage_jobs(plan, "control")["control"][0]
    assert job.config["mpc"]["steps"] == 30  # 40-step trial, T = 8: the run stays inside the reference
    problem = control_problem(store, job)
    assert problem.input_weight == pytest.approx(1500 * (0.08 / 10.0) ** 2, rel=1e-12)
    ctl = problem.controller()
    gain, mpc = ctl.gain, ctl.mpc
    rom = problem.rom
    art = store.open(job.ref)
    y, u, xh = art.load("outputs"), art.load("inputs"), art.load("estimates")
    x = np.zeros(rom.r)
    for k in range(30):
        assert np.allclose(xh[:, k], x, atol=1e-9 * max(1.0, np.abs(x).max()))
        plan_k = mpc.solve(x, problem.reference[:, k + 1:k + 9], u[:, k - 1] if k else np.zeros(rom.m))
        assert np.allclose(u[:, k], plan_k[:, 0], atol=1e-7 * problem.u_max)
        x = rom.A @ x + rom.B @ u[:, k] + gain @ (y[:, k] - rom.C @ x - rom.D @ u[:, k])
    assert np.abs(u).max() > 0 and art.attrs["e_r"] < 0.95


def test_physical_runs_score_the_last_five_seconds_without_the_clamped_points(trained):
    from eelrom.control.metrics import tracking_error

    plan0, store = trained
    plan = load_plan(TINY, ["simulate.steps=40", "simulate.run_trials=[40,17,36]", "control.reference=physical",
                            "control.experiments=[]", "control.steps=1000", "control.horizon=4",
                            "control.physical.wavenumber=[1.0]", "control.physical.profile=[B]"])
    with Executor(quiet=True) as ex:
        stages.run_stage("control", plan, store, ex, quiet=True)
    art = store.open(stages.stage_jobs(plan, "control")["control"][0].ref)
    y, ref = art.load("outputs"), art.load("reference")
    last5 = slice(1001 - 500, 1001)
    assert art.attrs["e_r"] == pytest.approx(tracking_error(ref, y, points=range(2, 20), window=last5), rel=1e-12)
    assert art.attrs["e_r"] != pytest.approx(tracking_error(ref, y, points=range(2, 20)), rel=1e-6)
    assert np.isnan(art.attrs["e_r_point"][:2]).all()  # the clamped head asks no motion: undefined


def test_a_robot_as_built_changes_the_plant_and_never_the_controller(trained, tmp_path):
    """Two runs of one controller and reference, on the nominal robot and on one as built: the deployed
    controllers are the same object to the last bit, the perturbed run's plant differs (softer, lagging,
    noisy), and its artifact keeps what the controller measured beside the robot's true outputs."""
    from eelrom.stages.control_runs import deployed_controller

    plan0, store = trained
    plan = load_plan(TINY, ["simulate.steps=40", "simulate.run_trials=[40,17,36]", "control.experiments=[]",
                            "control.steps=30", "control.horizon=8",
                            "control.plants=[{name: nominal}, {name: rig, moduli_scale: 0.8, regulator_lag: 0.05,"
                            " input_delay: 1, noise_std: 0.5, measurement_period: 2}]"])
    runs = stages.stage_jobs(plan, "control")["control"]
    assert [j.config.get("plant", {}).get("name") for j in runs] == [None, "rig"]
    nominal_key = stages.stage_jobs(load_plan(TINY, ["simulate.steps=40", "simulate.run_trials=[40,17,36]",
                                                     "control.experiments=[]", "control.steps=30",
                                                     "control.horizon=8"]), "control")["control"][0].ref.key
    assert runs[0].ref.key == nominal_key  # a nominal robot's run is the run without a plant section
    with Executor(quiet=True) as ex:
        stages.run_stage("control", plan, store, ex, quiet=True)
    a, b = (deployed_controller(store, j) for j in runs)
    assert np.array_equal(a.mpc.H, b.mpc.H) and np.array_equal(a.gain, b.gain)
    assert np.array_equal(a.disturbance.K, b.disturbance.K) and np.array_equal(a.reference, b.reference)
    nominal, rig = (store.open(j.ref) for j in runs)
    assert "measurements" not in nominal and "measurements" in rig
    y, m = rig.load("outputs"), rig.load("measurements")
    assert np.abs(m - y).max() > 0.5  # noise, hold and delay
    assert np.abs(rig.load("outputs") - nominal.load("outputs")).max() > 1e-3
    assert rig.attrs["plant"]["moduli_scale"] == 0.8 and nominal.attrs["plant"] == {"name": "nominal"}
    # the report draws e_r per robot and controller, and the results page tabulates it
    from eelrom.report.build import build_report
    from eelrom.report.markdown import results_markdown

    page = build_report(plan, store, tmp_path / "report").read_text()
    assert "the robot as built" in page and (tmp_path / "report" / "figures" / "feasible_plants.png").is_file()
    md = results_markdown(plan, store)
    rows = [line for line in md.splitlines() if line.startswith("| rig |") or line.startswith("| nominal |")]
    assert len(rows) == 2 and "## The robot as built" in md
    assert f"{rig.attrs['e_r']:.3f}" in rows[1] and f"{nominal.attrs['e_r']:.3f}" in rows[0]


def test_a_controller_no_better_than_zero_input_on_its_check_is_held_there(trained):
    """Each controller first tracks its ROM's first training trial on the nominal robot (its check run,
    shared by every run of it). A run whose check scores below control.check_threshold is the run
    without a check, to the bit; a run whose check does not is held at zero pressure throughout, so on
    the nominal robot it scores e_r = 1 exactly, and the deployed controller is held too."""
    from eelrom.stages.control_runs import deployed_controller

    plan0, store = trained
    base = ["simulate.steps=40", "simulate.run_trials=[40,17,36]", "control.experiments=[]", "control.steps=30",
            "control.horizon=8", "control.feasible_trials=[17]"]
    plans = {t: load_plan(TINY, [*base, f"control.check_threshold={t}"]) for t in ("null", "10.0", "1e-6")}
    for plan in plans.values():
        with Executor(quiet=True) as ex:
            stages.run_stage("control", plan, store, ex, quiet=True)
    (check,) = stages.stage_jobs(plans["10.0"], "control")["check"]
    assert not stages.stage_jobs(plans["null"], "control")["check"]
    assert check.ref.stage == "check" and check.config["reference"] == {"kind": "feasible", "trial": 40}
    assert check.config["mpc"]["check_threshold"] is None and "plant" not in check.config
    check_e_r = store.open(check.ref).attrs["e_r"]
    assert 0.0 < check_e_r < 1.0
    (free,), (passed,), (held,) = (stages.stage_jobs(plans[t], "control")["control"] for t in ("null", "10.0", "1e-6"))
    assert passed.upstream["check"] == held.upstream["check"] == check.ref and "check" not in free.upstream
    free, passed, held = (store.open(j.ref) for j in (free, passed, held))
    assert np.array_equal(passed.load("inputs"), free.load("inputs"))
    assert passed.attrs["held"] is False and passed.attrs["check_e_r"] == check_e_r
    assert np.abs(free.load("inputs")).max() > 0
    assert held.attrs["held"] is True and not np.any(held.load("inputs"))
    assert held.attrs["e_r"] == pytest.approx(1.0, abs=1e-12)
    job = stages.stage_jobs(plans["1e-6"], "control")["control"][0]
    assert deployed_controller(store, job).held
    assert not deployed_controller(store, stages.stage_jobs(plans["10.0"], "control")["control"][0]).held
    from eelrom.report.markdown import results_markdown

    assert "Held at zero input" not in results_markdown(plans["10.0"], store)
    note = [line for line in results_markdown(plans["1e-6"], store).splitlines() if line.startswith("Held at zero")]
    assert len(note) == 1 and f"(trial 40: e_r {check_e_r:.3f}, threshold 1e-06)" in note[0]
