"""Configs: keys are stable content hashes; bad input is one line and exit code 2."""

import subprocess
import sys

import pytest

from conftest import ROOT, run_cli
from eelrom.config import ConfigError, artifact_key, load_plan


def test_key_is_independent_of_key_order_and_process():
    a = {"b": 1, "a": {"y": 2.5, "x": [1, 2]}}
    b = {"a": {"x": [1, 2], "y": 2.5}, "b": 1}
    k = artifact_key("mesh", 1, a, {"up": "123"})
    assert k == artifact_key("mesh", 1, b, {"up": "123"})
    code = ("from eelrom.config import artifact_key;"
            "print(artifact_key('mesh', 1, {'a': {'x': [1, 2], 'y': 2.5}, 'b': 1}, {'up': '123'}))")
    other = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                           env={"PYTHONPATH": str(ROOT), "PYTHONHASHSEED": "12345"}, check=True)
    assert other.stdout.strip() == k


def test_key_changes_with_value_upstream_and_schema():
    base = artifact_key("mesh", 1, {"a": 1}, {"up": "123"})
    assert artifact_key("mesh", 1, {"a": 2}, {"up": "123"}) != base
    assert artifact_key("mesh", 1, {"a": 1}, {"up": "124"}) != base
    assert artifact_key("mesh", 2, {"a": 1}, {"up": "123"}) != base
    assert artifact_key("simulate", 1, {"a": 1}, {"up": "123"}) != base


def test_plan_keys_follow_config(tiny_plan):
    from eelrom import stages

    p2 = load_plan(ROOT / "pipelines" / "tiny.yaml", ["simulate.integrator.dt=0.005"])
    j1, j2 = stages.plan_jobs(tiny_plan), stages.plan_jobs(p2)
    assert j1["train"][0].ref.key != j2["train"][0].ref.key  # downstream of the changed trials
    assert j1["mesh"][0].ref == j2["mesh"][0].ref
    assert j1["simulate"][0].ref.key != j2["simulate"][0].ref.key
    # a changed mesh changes every downstream key
    p3 = load_plan(ROOT / "pipelines" / "tiny.yaml", ["mesh.size=70"])
    assert stages.stage_jobs(p3, "simulate")["simulate"][0].ref.key != j1["simulate"][0].ref.key
    # a trial's key does not depend on which other trials run
    p4 = load_plan(ROOT / "pipelines" / "tiny.yaml", ["simulate.run_trials=[17]"])
    assert stages.stage_jobs(p4, "simulate")["simulate"][0].ref == j1["simulate"][1].ref


def test_base_and_set_compose():
    plan = load_plan(None, ["mesh.base=mesh/tiny", "mesh.size=77"])
    assert plan.mesh.name == "tiny" and plan.mesh.size == 77


@pytest.mark.parametrize("sets, fragment", [
    (["mesh.sizee=3"], "unknown config key 'mesh.sizee'"),
    (["mesh.size=abc"], "mesh.size = 'abc'"),
    (["simulate.integrator.dt=-1"], "simulate.integrator.dt = -1"),
    (["simulate.material.young_silicone=-2000"], "young_silicone"),
    (["simulate.run_trials=[41]"], "1..40"),
    (["nosuchsection.a=1"], "not a plan section"),
    (["mesh.size"], "key.path=value"),
])
def test_bad_config_raises_one_line(sets, fragment):
    with pytest.raises(ConfigError) as exc:
        load_plan(None, sets)
    assert fragment in str(exc.value)
    assert "\n" not in str(exc.value)


@pytest.mark.parametrize("args, fragment", [
    (["mesh", "--set", "mesh.sizee=3"], "unknown config key"),
    (["simulate", "--set", "integrator.dt=0"], "simulate.integrator.dt = 0"),
    (["simulate", "--set", "trials.amplitude_high=5000"], "pressure_limit"),
    (["mesh", "--set", "geometry.wall"], "key.path=value"),
    (["run", "--set", "mesh.size=-1"], "mesh.size = -1"),
])
def test_cli_bad_config_exits_2_without_traceback(tmp_path, args, fragment):
    r = run_cli(*args, "--store", str(tmp_path / "s"), cwd=tmp_path)
    assert r.returncode == 2, r.stderr
    assert "Traceback" not in r.stderr + r.stdout
    lines = [l for l in r.stderr.strip().splitlines() if l.strip()]
    assert len(lines) == 1 and fragment in " ".join(lines), r.stderr
    assert not (tmp_path / "s").exists() or not any((tmp_path / "s").rglob("zarr.json"))


def test_profiles_set_the_choices_where_paper_and_study_code_differ_and_the_plan_wins():
    from conftest import ROOT
    from eelrom.config import load_plan
    from eelrom.stages import plan_jobs

    tiny = ROOT / "pipelines" / "tiny.yaml"
    default, paper, study = (load_plan(tiny, [f"profile={p}"]) for p in ("eelrom", "paper", "study-code"))
    assert default.simulate.trials.phases_deg == (0.0, -120.0, -240.0)
    assert paper.simulate.trials.phases_deg == (0.0, 120.0, 240.0)
    assert (paper.control.previous_input, paper.control.observer_timing) == ("applied", "predictor")
    assert (study.control.previous_input, study.control.observer_timing) == ("zero", "current")
    assert (paper.control.feasible_steps, study.control.feasible_steps, default.control.feasible_steps) == (1000, 500,
                                                                                                         None)
    assert default.simulate.integrator.rayleigh_mass == default.simulate.integrator.rayleigh_stiffness == 0.0
    # what the plan or --set says wins over the profile
    assert load_plan(tiny, ["profile=study-code", "control.previous_input=applied"]).control.previous_input == "applied"
    # the profiles change the artifacts they should: the trials (phases) and the control runs
    keys = {p: {s: {j.ref.key for j in js} for s, js in plan_jobs(pl).items()}
            for p, pl in (("eelrom", default), ("paper", paper))}
    assert keys["eelrom"]["mesh"] == keys["paper"]["mesh"]
    assert not keys["eelrom"]["simulate"] & keys["paper"]["simulate"]
    with pytest.raises(ConfigError, match="profile"):
        load_plan(tiny, ["profile=matlab"])


def test_feasible_runs_keep_the_horizon_inside_the_trial_by_default():
    from conftest import ROOT
    from eelrom.config import load_plan
    from eelrom.stages.jobs import control_jobs

    plan = load_plan(ROOT / "pipelines" / "paper.yaml")
    runs = control_jobs(plan)[2]
    steps = {r.config["reference"]["kind"]: r.config["mpc"]["steps"] for r in runs}
    # 1000-step trials, T = 499: the longest run whose reference y*_{k+1..k+T} stays in the trial is 501 steps
    assert steps == {"feasible": 501, "bio": 1000, "physical": 1000}
    study = control_jobs(load_plan(ROOT / "pipelines" / "paper.yaml", ["profile=study-code"]))[2]
    assert {r.config["mpc"]["steps"] for r in study if r.config["reference"]["kind"] == "feasible"} == {500}
    bio = [r for r in runs if r.config["reference"]["kind"] == "bio"]
    assert len(bio) == 36 and {r.config["reference"]["wavenumber_unit"] for r in bio} == {"waves_per_body_length"}


def test_plan_names_and_control_ref_resolve_on_the_command_line(tmp_path):
    """`eelrom status paper` finds the bundled plan by name; `control --ref bio` replaces the experiments
    (on an empty store it stops at the first missing upstream, naming the command that makes it)."""
    (tmp_path / "s").mkdir()
    r = run_cli("status", "paper", "--store", str(tmp_path / "s"), "--quiet")
    assert r.returncode == 0, r.stderr
    assert "missing" in r.stdout and "0 complete" in r.stdout
    r = run_cli("control", "-c", "tiny", "--ref", "bio", "--store", str(tmp_path / "s"), "--quiet")
    assert r.returncode == 1
    assert "does not exist" in r.stderr and "make it with `eelrom" in r.stderr
    assert len(r.stderr.strip().splitlines()) == 1


def test_plan_sections_give_the_robot_code_its_plain_settings():
    """The pydantic sections take their defaults from the robot code's dataclasses and convert to them;
    a plan's values arrive unchanged (lists as tuples), and the schedule's entries convert too."""
    from eelrom.config import GeometryConfig, IntegratorConfig, MaterialConfig, MeshConfig, TrialsConfig
    from eelrom.fem.params import Dataset, EelGeometry, Integrator, Material, MeshSizes, ScheduledTrial

    assert GeometryConfig().params() == EelGeometry() and MeshConfig().params() == MeshSizes()
    assert MaterialConfig().params() == Material() and IntegratorConfig().params() == Integrator()
    assert TrialsConfig().params() == Dataset()
    g = GeometryConfig(segments=[(-300.0, -120.0)], couples=[(-330.0, -300.0)]).params()
    assert g.segments == ((-300.0, -120.0),) and g.length == 1117.0
    assert IntegratorConfig(dt=0.005, linear_solver="direct").params() == Integrator(dt=0.005, linear_solver="direct")
    d = TrialsConfig(schedule=[{"frequency": 0.5, "amplitude": [1.0, -1.0], "phase_deg": [0.0, 90.0]}]).params()
    assert d.schedule == (ScheduledTrial(frequency=0.5, amplitude=(1.0, -1.0), phase_deg=(0.0, 90.0)),)


@pytest.mark.parametrize("command", ["mesh", "simulate", "train", "estimate", "control", "report", "import",
                                     "run", "status", "verify", "serve", "plant"])
def test_every_command_takes_the_plan_as_an_argument_and_as_c(command, tmp_path):
    """One convention: `eelrom CMD PLAN` and `eelrom CMD -c PLAN` name the same plan for every command."""
    for args in (["no-such-plan"], ["-c", "no-such-plan"]):
        r = run_cli(command, *args, "--store", str(tmp_path / "s"))
        assert r.returncode != 0 and "no-such-plan" in r.stderr, (command, args, r.stderr)
        assert "unexpected extra argument" not in r.stderr and "No such option" not in r.stderr


def test_a_recorded_plans_control_settings_are_refused_on_a_simulated_plan():
    from eelrom.config import load_plan

    for setting in ("control.u_max=5", "control.input_pairs=[[0,1]]"):
        with pytest.raises(Exception, match=f"{setting.split('=')[0]} is for recorded plans"):
            load_plan(None, [setting])
