"""What a plan makes: one :class:`Job` (artifact key, config, upstream keys) per artifact.

Keys are computed from configs alone (a stage's key hashes its config and its
upstream keys), so ``status`` knows every artifact of a plan before anything
runs, and a rerun skips what is complete. Impossible requests (an odd LOpInf r,
a trial the dataset lacks) are refused when the jobs are made, before any work starts.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass, field, replace
from pathlib import Path

from ..config import ControlConfig, EstimateConfig, Plan, artifact_key, canonical_json
from ..schema import Strict
from ..errors import EelromError
from ..store import ArtifactRef
from ..rom.methods import METHODS

# A stage's number goes up when its results change for the same config, so older artifacts are not reused.
# mesh 2: the general robot (fixed set, output axes, chamber inputs). mesh 3: spline faces by MeshAdapt. control 2: u_T (ROMs with D != 0) is penalized like every input. control 3: the robot as built, stabilized ROMs, back-off. estimate 2: records input_outside.
SCHEMA = {"mesh": 3, "calibration": 1, "simulate": 1, "pod": 1, "train": 1, "estimate": 2, "estimate_table": 1,
          "check": 1, "control": 3}
STAGE_ORDER = ("mesh", "simulate", "train", "estimate", "control", "report")


class PodJob(Strict):
    """A POD job's config: the training trials, the basis rank, the columns kept per trial."""

    trials: list[int]
    rank: int
    per_trial_rank: int


class RomJob(Strict):
    """A ROM job's config: method, dimension, training trials and the method's sweep options."""

    method: str
    r: int
    trials: list[int]
    options: dict


class EstimateJob(EstimateConfig):
    """An estimate job's config: the estimate section and the trials the ROM was not trained on."""

    test_trials: list[int]


@dataclass(frozen=True)
class Job:
    """One artifact to make: where it goes, its config, and its upstream refs; a control run also
    carries the job of its check (:func:`check_job`), which ``upstream["check"]`` names."""

    ref: ArtifactRef
    config: dict
    upstream: dict[str, ArtifactRef] = field(default_factory=dict)
    check: "Job | None" = field(default=None, compare=False, repr=False)


def _job(stage: str, config: dict, upstream: dict[str, ArtifactRef], command: str,
         identity: dict | None = None) -> Job:
    """The job of ``config``; its key hashes ``identity`` (default: the config) and the upstream keys."""
    key = artifact_key(stage, SCHEMA[stage], config if identity is None else identity,
                       {k: r.key for k, r in upstream.items()})
    return Job(ArtifactRef(stage, key, command), config, upstream)


def mesh_jobs(plan: Plan) -> list[Job]:
    """The mesh; a robot file's mesh is keyed by the content of the file and of every file it names.
    Empty for a recorded dataset, which has no robot in eelrom."""
    if plan.simulate.recorded:
        return []
    cfg = plan.mesh.model_dump(mode="json")
    if plan.mesh.robot is None:
        return [_job("mesh", cfg, {}, "eelrom mesh")]
    from ..mesh.robot_file import robot_digest

    return [_job("mesh", {"robot": plan.mesh.robot}, {}, "eelrom mesh", identity={"robot": robot_digest(plan.mesh.robot)})]


def calibration_job(plan: Plan) -> Job | None:
    sim = plan.simulate
    if sim.trials.amplitude_high != "auto" or sim.recorded:
        return None
    cfg = {"material": sim.material.model_dump(mode="json"), "target_bend_deg": sim.trials.target_bend_deg}
    if plan.mesh.robot is not None:  # the robot file's target, in mm
        from ..mesh.robot_file import UNIT_MM, load_robot_file

        robot = load_robot_file(plan.mesh.robot)
        if robot.calibration is None:
            raise EelromError(f"robot file {plan.mesh.robot} has no calibration section: give one, or set "
                              "simulate.trials.amplitude_high in kPa")
        cfg = {"robot_calibration": robot.calibration.model_dump(mode="json"), "unit_mm": UNIT_MM[robot.units],
               "size_mm": robot.mesh.size * UNIT_MM[robot.units]}
    return _job("calibration", cfg, {"mesh": mesh_jobs(plan)[0].ref}, "eelrom simulate")


def trial_job(plan: Plan, trial: int) -> Job:
    """The artifact of one trial; its key does not depend on which other trials run."""
    if plan.simulate.recorded:
        return recorded_job(plan, trial)
    sim = plan.simulate.model_dump(mode="json", exclude={"recorded"})
    sim.pop("run_trials")
    upstream = {"mesh": mesh_jobs(plan)[0].ref}
    cal = calibration_job(plan)
    if cal is not None:
        upstream["calibration"] = cal.ref
    cfg = {**sim, "trial": trial}
    schedule = sim["trials"].get("schedule")
    if not schedule:
        return _job("simulate", cfg, upstream, "eelrom simulate")
    # a scheduled trial is keyed by its own entry (a CSV by the file's bytes, not where it is)
    entry = dict(schedule[trial - 1])
    if entry.get("csv"):
        from pathlib import Path

        from ..store import file_digest

        if not Path(entry["csv"]).is_file():
            raise EelromError(f"simulate.trials.schedule: trial {trial}'s file {entry['csv']} does not exist")
        entry["csv"] = file_digest(Path(entry["csv"]))
    identity = {**cfg, "trials": {**sim["trials"], "schedule": [entry]}}
    return _job("simulate", cfg, upstream, "eelrom simulate", identity=identity)


def recorded_job(plan: Plan, trial: int) -> Job:
    """A recorded trial's artifact (``eelrom import``), keyed by the file's bytes and how it is read."""
    from pathlib import Path

    from ..store import file_digest

    entry = plan.simulate.recorded[trial - 1].model_dump(mode="json")
    if not Path(entry["file"]).is_file():
        raise EelromError(f"simulate.recorded: trial {trial}'s file {entry['file']} does not exist")
    cfg = {"recorded": entry, "dt": plan.simulate.integrator.dt, "trial": trial}
    identity = {**cfg, "recorded": {**entry, "file": file_digest(Path(entry["file"]))}}
    return _job("simulate", cfg, {}, "eelrom import", identity=identity)


def recorded_shape(plan: Plan) -> tuple[int, int, bool]:
    """(fewest samples of a trial, inputs, whether every trial has states) of a recorded dataset."""
    from pathlib import Path

    dt = plan.simulate.integrator.dt
    return _recorded_shape(tuple((canonical_json(e.model_dump(mode="json")), Path(e.file).stat().st_mtime_ns)
                                 for e in plan.simulate.recorded), dt)


@functools.lru_cache(maxsize=16)
def _recorded_shape(entries: tuple, dt: float) -> tuple[int, int, bool]:
    from ..config import RecordedTrial
    from ..errors import RecordingError
    from ..recordings import read_recording

    shapes, files = [], []
    for text, _ in entries:
        e = RecordedTrial.model_validate_json(text)
        try:
            shapes.append(read_recording(e.file, dt, time=e.time, inputs=e.inputs, outputs=e.outputs,
                                         nonuniform=e.nonuniform))
        except RecordingError as exc:
            message = str(exc)
            raise RecordingError(message if e.file in message else f"{e.file}: {message}") from None
        files.append(e.file)
    first = shapes[0]
    for d, f in zip(shapes[1:], files[1:]):
        if d["inputs"].shape[0] != first["inputs"].shape[0] or d["outputs"].shape[0] != first["outputs"].shape[0]:
            raise RecordingError(f"simulate.recorded: {f} has {d['inputs'].shape[0]} inputs and {d['outputs'].shape[0]} "
                                 f"outputs, {files[0]} {first['inputs'].shape[0]} and {first['outputs'].shape[0]}: "
                                 "every trial must have the same")
    return (min(len(d["time"]) for d in shapes), shapes[0]["inputs"].shape[0],
            all(d["states"] is not None for d in shapes))


def simulate_jobs(plan: Plan) -> list[Job]:
    return [trial_job(plan, t) for t in plan.simulate.trial_numbers]


def _check_trials(plan: Plan, trials: list[int], what: str) -> None:
    missing = [t for t in trials if t not in plan.simulate.trial_numbers]
    if missing:
        raise EelromError(f"{what} uses trial(s) {missing} that are not in the dataset; "
                          f"add them to simulate.run_trials")


def pod_job(plan: Plan, trials: list[int]) -> Job:
    """The POD basis of one training set: the largest LOpInf r/2 of the plan, or DMDc's projection rank."""
    sweep = plan.train.lopinf
    rs = list(sweep.r) + [c.r for _, exp in plan.control.experiment_configs() for c in exp.controllers
                          if c.method == "lopinf"]
    cfg = {"trials": list(trials), "rank": max(max(rs) // 2, plan.train.dmdc.projection_rank or 0),
           "per_trial_rank": sweep.per_trial_rank}
    return _job("pod", cfg, {f"trial{t}": trial_job(plan, t).ref for t in trials}, "eelrom train")


def rom_job(plan: Plan, method: str, r: int, trials: list[int], pods: dict) -> Job:
    """The artifact of one ROM (sweep point or controller); adds its POD job to ``pods``."""
    sweep = getattr(plan.train, method)
    _check_trials(plan, trials, f"a {method} ROM")
    if method not in METHODS:
        raise EelromError(f"ROM method '{method}' is not one of {', '.join(METHODS)}")
    states = True
    if plan.simulate.recorded:
        samples, n_inputs, states = recorded_shape(plan)
        if METHODS[method].needs_states and not states:
            raise EelromError(f"{method} needs the trials' states (n, K) and the recorded trials give outputs only: "
                              "train dmdc or era, or record the states")
    else:
        samples, n_inputs = plan.simulate.steps + 1, independent_inputs(plan)
    METHODS[method].refuse(r, trials, samples, sweep, n_inputs)
    upstream = {f"trial{t}": trial_job(plan, t).ref for t in trials}
    if states and METHODS[method].uses_basis(sweep):
        key = tuple(trials)
        pods.setdefault(key, pod_job(plan, trials))
        upstream["pod"] = pods[key].ref
    cfg = {"method": method, "r": r, "trials": list(trials),
           "options": sweep.model_dump(mode="json", exclude={"r", "trial_sets"})}
    return _job("train", cfg, upstream, "eelrom train")


def train_jobs(plan: Plan) -> tuple[list[Job], list[Job]]:
    """(POD jobs, ROM jobs) of the training sweep; impossible requests are refused."""
    pods, roms = {}, []
    for method in METHODS:
        sweep = getattr(plan.train, method)
        for trials in sweep.trial_sets if sweep.r else []:
            for r in sweep.r:
                roms.append(rom_job(plan, method, r, trials, pods))
    return list(pods.values()), roms


def independent_inputs(plan: Plan) -> int:
    """Independent input channels of the plan's robot (the eel: one per segment)."""
    if plan.mesh.robot is None:
        return len(plan.mesh.geometry.segments)
    from ..mesh.robot_file import load_robot_file

    return load_robot_file(plan.mesh.robot).n_independent_inputs



def estimate_jobs(plan: Plan, roms: list[Job]) -> list[Job]:
    """One artifact per ROM: its errors on every dataset trial it was not trained on."""
    cfg = plan.estimate.model_dump(mode="json")
    jobs = []
    for rom in roms:
        tests = [t for t in plan.simulate.trial_numbers if t not in rom.config["trials"]]
        if not tests:
            continue
        upstream = {"rom": rom.ref, **{f"trial{t}": trial_job(plan, t).ref for t in tests}}
        jobs.append(_job("estimate", {**cfg, "test_trials": tests}, upstream, "eelrom estimate"))
    return jobs


def reference_specs(c: ControlConfig) -> list[dict]:
    """The references of one control experiment, as small JSON specs."""
    if c.reference == "feasible":
        return [{"kind": "feasible", "trial": t} for t in c.feasible_trials]
    if c.reference == "bio":
        g = c.bio
        specs = [{"kind": "bio", "amplitude": g.amplitude, "alpha": a, "frequency": f, "wavenumber": k,
                  "wavenumber_unit": g.wavenumber_unit} for f in g.frequency for a in g.alpha for k in g.wavenumber]
    elif c.physical.marker_csv:
        g = c.physical
        import hashlib

        specs = []
        for path in g.marker_csv:
            p = Path(path)
            if not p.is_file():
                raise EelromError(f"control.physical.marker_csv: {path} does not exist")
            specs.append({"kind": "physical_csv", "path": str(p.resolve()),
                          "sha256": hashlib.sha256(p.read_bytes()).hexdigest()[:16]})
    else:
        g = c.physical
        specs = [{"kind": "physical", "wavenumber": k, "profile": prof, "frequency": g.frequency,
                  "lag": g.actuator_lag} for k in g.wavenumber for prof in g.profile]
    # "zero": what the reference is a displacement from (control_reference); it is part of the key
    return [{**sp, "zero": "rest"} for sp in specs]


def feasible_steps(c: ControlConfig, trial_steps: int) -> int:
    """Steps of a feasible-reference run: ``c.feasible_steps``, or the longest run (at most ``c.steps``)
    whose horizon stays inside a trial of ``trial_steps`` steps (its samples 0..trial_steps)."""
    if c.feasible_steps is not None:
        return c.feasible_steps
    return min(c.steps, trial_steps - c.horizon) if trial_steps > c.horizon else c.steps


def control_experiments(plan: Plan, checks: dict | None = None) -> list[tuple[str, list[Job]]]:
    """(name, control runs) of each experiment of the plan; a run shared by experiments appears in each.

    A run's ``mpc`` settings hold the steps it runs: ``steps`` for bio and physical references,
    :func:`feasible_steps` for feasible ones. With ``control.check_threshold`` every run has its
    controller's check run upstream (:func:`check_job`), which is added to ``checks`` (key: job).
    A recorded dataset's robot is not in eelrom: its runs are controllers to serve (``eelrom serve``)
    on its recorded feasible references, none to run, and only when the plan names its controllers
    and references.
    """
    out = []
    recorded = bool(plan.simulate.recorded)
    if recorded and not {"controllers", "feasible_trials"} <= plan.control.model_fields_set:
        return out
    trial_steps = recorded_shape(plan)[0] - 1 if recorded else plan.simulate.steps
    for name, c in plan.control.experiment_configs():
        mpc_cfg = c.model_dump(mode="json", exclude={"reference", "controllers", "feasible_trials", "bio", "physical",
                                                      "experiments", "feasible_steps", "plants", "u_max", "input_pairs"})
        if mpc_cfg["check_threshold"] is None or recorded:  # no check: nothing of it in the runs' configs
            del mpc_cfg["check_threshold"]
        if recorded:
            if c.reference != "feasible":
                raise EelromError("a recorded plan's controllers track its recorded trials (control.reference: "
                                  f"feasible), not {c.reference} references of the eel's centerline")
            mpc_cfg.update(u_max=c.u_max, input_pairs=[list(p) for p in c.input_pairs])
        feasible_cfg = {**mpc_cfg, "steps": feasible_steps(c, trial_steps)}
        runs = []
        for spec in c.controllers:
            rj = rom_job(plan, spec.method, spec.r, list(spec.trials), {})
            common = {"rom": rj.ref, **({} if recorded else {"mesh": mesh_jobs(plan)[0].ref}),
                      "dataset": trial_job(plan, spec.trials[0]).ref,
                      **{f"training{i}": trial_job(plan, t).ref for i, t in enumerate(spec.trials)}}
            check = None
            if "check_threshold" in mpc_cfg:
                check = check_job(plan, spec.model_dump(mode="json"), feasible_cfg, common)
                common["check"] = check.ref
                if checks is not None:
                    checks.setdefault(check.ref.key, check)
            for ref in reference_specs(c):
                upstream = dict(common)
                if ref["kind"] == "feasible":
                    _check_trials(plan, [ref["trial"]], "control.feasible_trials")
                    upstream["reference"] = trial_job(plan, ref["trial"]).ref
                cfg = {"controller": spec.model_dump(mode="json"), "reference": ref,
                       "mpc": feasible_cfg if ref["kind"] == "feasible" else mpc_cfg}
                for plant in c.plants:  # a nominal robot's run has no plant entry: its key is the study's
                    perturbed = plant.perturbation()
                    plant_cfg = {"plant": {"name": plant.name, **perturbed}} if perturbed else {}
                    runs.append(replace(_job("control", {**cfg, **plant_cfg}, upstream, "eelrom control"), check=check))
        out.append((name, runs))
    return out


def check_job(plan: Plan, controller: dict, feasible_cfg: dict, upstream: dict) -> Job:
    """A controller's check: the control run that tracks its ROM's first training trial on the nominal
    robot, with the settings of ``feasible_cfg`` and no check of its own. ``upstream``: the run's ROM,
    mesh, dataset and training trials.

    Returns
    -------
    Job
    """
    trial = controller["trials"][0]
    cfg = {"controller": controller, "reference": {"kind": "feasible", "trial": trial},
           "mpc": {**feasible_cfg, "check_threshold": None}}
    return _job("check", cfg, {**upstream, "reference": trial_job(plan, trial).ref}, "eelrom control")


def describe_reference(ref: dict) -> str:
    """A reference spec in a few words: ``trial 39``, ``bio f=1 Hz alpha=0.5 k=1``, ``physical k=1 AF``.

    Returns
    -------
    str
    """
    kind = ref.get("kind")
    if kind == "feasible":
        return f"trial {ref['trial']}"
    if kind == "bio":
        return f"bio f={ref['frequency']:g} Hz alpha={ref['alpha']:g} k={ref['wavenumber']:g}"
    if kind == "physical":
        return f"physical k={ref['wavenumber']:g} {ref['profile']}"
    return f"markers {Path(ref.get('path', '?')).name}"


def describe_job(job: Job) -> str:
    """What one artifact holds, as a person would name it (``eelrom status -a``).

    Returns
    -------
    str
        e.g. ``trial 39``, ``lopinf r=18 on 40,17,36``, ``lopinf r=18 on 40,17,36, trial 39, plant lag50``.
    """
    c, stage = job.config, job.ref.stage
    if stage == "simulate":
        return f"trial {c.get('trial')}"
    if stage == "pod":
        return f"POD rank {c['rank']} on {','.join(map(str, c['trials']))}"
    if stage == "train":
        return f"{c['method']} r={c['r']} on {','.join(map(str, c['trials']))}"
    if stage == "estimate":
        return f"its ROM on {len(c['test_trials'])} test trials"
    if stage in ("check", "control"):
        s = c["controller"]
        plant = c.get("plant", {}).get("name", "nominal")
        return (f"{s['method']} r={s['r']} on {','.join(map(str, s['trials']))}, {describe_reference(c['reference'])}"
                + ("" if plant == "nominal" else f", plant {plant}"))
    return ""


def control_jobs(plan: Plan) -> tuple[list[Job], list[Job], list[Job], list[Job]]:
    """(POD jobs, ROM jobs, control runs, check runs) of all the plan's control experiments, each
    artifact once. The check runs (:func:`check_job`) come before the runs that read them.

    The runs interleave the experiments (the first run of each, then the second, ...), and within an
    experiment every controller runs a reference before any runs the next one, so that a plan stopped
    part way has some of every experiment to report, with its controllers on the same references.
    """
    pods, roms, runs = {}, {}, {}
    if plan.simulate.recorded:
        return [], [], [], []
    for _, c in plan.control.experiment_configs():
        for spec in c.controllers:
            rj = rom_job(plan, spec.method, spec.r, list(spec.trials), pods)
            roms.setdefault(rj.ref.key, rj)
    checks: dict[str, Job] = {}
    queues = [_reference_major(exp_runs) for _, exp_runs in control_experiments(plan, checks)]
    for i in range(max(map(len, queues), default=0)):
        for q in queues:
            if i < len(q):
                runs.setdefault(q[i].ref.key, q[i])
    return list(pods.values()), list(roms.values()), list(runs.values()), list(checks.values())


def _reference_major(runs: list[Job]) -> list[Job]:
    """``runs`` grouped by reference, in the order the references first appear (stable within a group)."""
    order: dict[str, int] = {}
    for j in runs:
        order.setdefault(canonical_json(j.config["reference"]), len(order))
    return sorted(runs, key=lambda j: order[canonical_json(j.config["reference"])])


def stage_jobs(plan: Plan, stage: str) -> dict[str, list[Job]]:
    """The artifacts one CLI stage makes, in order (only that stage's configs are checked)."""
    if stage == "mesh":
        return {"mesh": mesh_jobs(plan)}
    if stage == "simulate":
        cal = calibration_job(plan)
        return {"calibration": [cal] if cal else [], "simulate": simulate_jobs(plan)}
    if stage == "train":
        pods, roms = train_jobs(plan)
        return {"pod": pods, "train": roms}
    if stage == "estimate":
        est = estimate_jobs(plan, train_jobs(plan)[1])
        table = _job("estimate_table", {"rows": "rom x law x test trial"},
                     {f"e{i}": j.ref for i, j in enumerate(est)}, "eelrom estimate")
        return {"estimate": est, "estimate_table": [table] if est else []}
    if stage == "control":
        pods, roms, runs, checks = control_jobs(plan)
        return {"pod": pods, "train": roms, "check": checks, "control": runs}
    raise EelromError(f"stage '{stage}' is not available in this version of eelrom yet")


def plan_jobs(plan: Plan) -> dict[str, list[Job]]:
    """Every artifact of a plan, by stage (in pipeline order), without duplicates."""
    out: dict[str, list[Job]] = {}
    for stage in available_stages():
        for name, jobs in stage_jobs(plan, stage).items():
            have = {j.ref for j in out.get(name, [])}
            out.setdefault(name, []).extend(j for j in jobs if j.ref not in have)
    return out


def available_stages() -> tuple[str, ...]:
    return ("mesh", "simulate", "train", "estimate", "control")
