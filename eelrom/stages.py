"""Wiring: each stage as "plan section + upstream artifacts -> artifacts".

Keys are computed from configs alone (a stage's key hashes its config and its
upstream keys), so ``status`` knows every artifact of a plan before anything
runs, and a rerun skips what is complete. The numerical packages never see the
store; this module loads their inputs and writes their outputs.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from .config import ControlConfig, MeshConfig, Plan, SimulateConfig, artifact_key
from .errors import EelromError, SimulationDiverged
from .parallel import Executor
from .store import Artifact, ArtifactRef, ArtifactStore

# A stage's number goes up when its results change for the same config, so older artifacts are not reused.
# control 2: u_T (ROMs with D != 0) is penalized like every input. estimate 2: records input_outside.
SCHEMA = {"mesh": 1, "calibration": 1, "simulate": 1, "pod": 1, "train": 1, "estimate": 2, "estimate_table": 1,
          "control": 2}
METHODS = ("lopinf", "dmdc", "era")
STAGE_ORDER = ("mesh", "simulate", "train", "estimate", "control", "report")


@dataclass(frozen=True)
class Job:
    """One artifact to make: where it goes, its config, and its upstream refs."""

    ref: ArtifactRef
    config: dict
    upstream: dict[str, ArtifactRef] = field(default_factory=dict)


@dataclass
class RunSummary:
    stage: str
    computed: list[str] = field(default_factory=list)
    skipped: list[str] = field(default_factory=list)

    def __str__(self) -> str:
        return f"{self.stage}: {len(self.computed)} computed, {len(self.skipped)} already complete"


# --------------------------------------------------------------------------- jobs per stage


def _job(stage: str, config: dict, upstream: dict[str, ArtifactRef], command: str) -> Job:
    key = artifact_key(stage, SCHEMA[stage], config, {k: r.key for k, r in upstream.items()})
    return Job(ArtifactRef(stage, key, command), config, upstream)


def mesh_jobs(plan: Plan) -> list[Job]:
    return [_job("mesh", plan.mesh.model_dump(mode="json"), {}, "eelrom mesh")]


def calibration_job(plan: Plan) -> Job | None:
    sim = plan.simulate
    if sim.trials.amplitude_high != "auto":
        return None
    cfg = {"material": sim.material.model_dump(mode="json"), "target_bend_deg": sim.trials.target_bend_deg}
    return _job("calibration", cfg, {"mesh": mesh_jobs(plan)[0].ref}, "eelrom simulate")


def trial_job(plan: Plan, trial: int) -> Job:
    """The artifact of one trial; its key does not depend on which other trials run."""
    sim = plan.simulate.model_dump(mode="json")
    sim.pop("run_trials")
    upstream = {"mesh": mesh_jobs(plan)[0].ref}
    cal = calibration_job(plan)
    if cal is not None:
        upstream["calibration"] = cal.ref
    return _job("simulate", {**sim, "trial": trial}, upstream, "eelrom simulate")


def simulate_jobs(plan: Plan) -> list[Job]:
    return [trial_job(plan, t) for t in plan.simulate.run_trials]


def _check_trials(plan: Plan, trials: list[int], what: str) -> None:
    missing = [t for t in trials if t not in plan.simulate.run_trials]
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
    if method == "lopinf" and r % 2:
        raise EelromError(f"LOpInf needs an even r (state [q; q']), got r = {r}")
    _check_r(method, r, trials, plan.simulate.steps + 1, sweep)
    upstream = {f"trial{t}": trial_job(plan, t).ref for t in trials}
    if method == "lopinf" or (method == "dmdc" and sweep.projection_rank):
        key = tuple(trials)
        pods.setdefault(key, pod_job(plan, trials))
        upstream["pod"] = pods[key].ref
    cfg = {"method": method, "r": r, "trials": list(trials),
           "options": sweep.model_dump(mode="json", exclude={"r", "trial_sets"})}
    return _job("train", cfg, upstream, "eelrom train")


def train_jobs(plan: Plan) -> tuple[list[Job], list[Job]]:
    """(POD jobs, ROM jobs) of the training sweep; impossible requests are refused here."""
    pods, roms = {}, []
    for method in METHODS:
        sweep = getattr(plan.train, method)
        for trials in sweep.trial_sets if sweep.r else []:
            for r in sweep.r:
                roms.append(rom_job(plan, method, r, trials, pods))
    return list(pods.values()), roms


def _check_r(method: str, r: int, trials: list[int], steps: int, sweep) -> None:
    """Bounds that need no data: refuse before any work starts."""
    if method == "lopinf" and r // 2 > len(trials) * steps:
        raise EelromError(f"lopinf r = {r} needs {r // 2} POD vectors but {len(trials)} trial(s) of {steps} "
                          f"samples have at most {len(trials) * steps}")
    if method == "dmdc" and r > len(trials) * (steps - 1):
        raise EelromError(f"dmdc r = {r} exceeds the {len(trials) * (steps - 1)} snapshot pairs of trials {trials}")
    if method == "era":
        th = sweep.hankel_size or steps // 2 - 1
        if 2 * th + 1 > steps:
            raise EelromError(f"era hankel_size = {th} needs {2 * th + 1} samples per trial, trials have {steps}")
        if r > th * 3:
            raise EelromError(f"era r = {r} exceeds what a Hankel size of {th} with 3 independent inputs can realize")
        if sweep.markov == "direct" and len(trials) > 1:
            raise EelromError(f"era markov = 'direct' uses one trial; trial set {trials} has {len(trials)}")


def estimate_jobs(plan: Plan, roms: list[Job]) -> list[Job]:
    """One artifact per ROM: its errors on every dataset trial it was not trained on."""
    cfg = plan.estimate.model_dump(mode="json")
    jobs = []
    for rom in roms:
        tests = [t for t in plan.simulate.run_trials if t not in rom.config["trials"]]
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
        from pathlib import Path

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


def control_experiments(plan: Plan) -> list[tuple[str, list[Job]]]:
    """(name, control runs) of each experiment of the plan; a run shared by experiments appears in each."""
    out = []
    for name, c in plan.control.experiment_configs():
        mpc_cfg = c.model_dump(mode="json", exclude={"reference", "controllers", "feasible_trials", "bio",
                                                      "physical", "experiments"})
        runs = []
        for spec in c.controllers:
            rj = rom_job(plan, spec.method, spec.r, list(spec.trials), {})
            for ref in reference_specs(c):
                upstream = {"rom": rj.ref, "mesh": mesh_jobs(plan)[0].ref,
                            "dataset": trial_job(plan, spec.trials[0]).ref}
                if ref["kind"] == "feasible":
                    _check_trials(plan, [ref["trial"]], "control.feasible_trials")
                    upstream["reference"] = trial_job(plan, ref["trial"]).ref
                cfg = {"controller": spec.model_dump(mode="json"), "reference": ref, "mpc": mpc_cfg}
                runs.append(_job("control", cfg, upstream, "eelrom control"))
        out.append((name, runs))
    return out


def control_jobs(plan: Plan) -> tuple[list[Job], list[Job], list[Job]]:
    """(POD jobs, ROM jobs, control runs) of all the plan's control experiments, each artifact once.

    The runs interleave the experiments (the first run of each, then the second, ...), so that a
    plan stopped part way has some of every experiment to report.
    """
    pods, roms, runs = {}, {}, {}
    for _, c in plan.control.experiment_configs():
        for spec in c.controllers:
            rj = rom_job(plan, spec.method, spec.r, list(spec.trials), pods)
            roms.setdefault(rj.ref.key, rj)
    queues = [exp_runs for _, exp_runs in control_experiments(plan)]
    for i in range(max(map(len, queues), default=0)):
        for q in queues:
            if i < len(q):
                runs.setdefault(q[i].ref.key, q[i])
    return list(pods.values()), list(roms.values()), list(runs.values())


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
        pods, roms, runs = control_jobs(plan)
        return {"pod": pods, "train": roms, "control": runs}
    raise EelromError(f"stage '{stage}' is not available in this version of eelrom yet")


def plan_jobs(plan: Plan) -> dict[str, list[Job]]:
    """Every artifact of a plan, by stage (in pipeline order), without duplicates."""
    out: dict[str, list[Job]] = {}
    for stage in available_stages():
        for name, jobs in stage_jobs(plan, stage).items():
            have = {j.ref for j in out.get(name, [])}
            out.setdefault(name, []).extend(j for j in jobs if j.ref not in have)
    return out


# --------------------------------------------------------------------------- runners


def _run_mesh(store: ArtifactStore, job: Job, force: bool, log: Callable[[str], None]) -> None:
    from .robot.geometry import build_mesh

    cfg = MeshConfig.model_validate(job.config)
    t0 = time.perf_counter()
    mesh = build_mesh(cfg)
    with store.writer(job.ref, config=job.config, force=force) as w:
        write_mesh(w, mesh)
        w.attrs["summary"] = mesh_summary(mesh)
        w.attrs["meta"] = {"mesh_seconds": time.perf_counter() - t0}


def write_mesh(w, mesh) -> None:
    w.write("nodes", mesh.nodes, ("node", "xyz"))
    w.write("tets", mesh.tets, ("tet", "vertex"))
    w.write("region", mesh.region, ("tet",))
    w.write("quality", mesh.quality, ("tet",))
    w.write("tris", mesh.tris, ("tri", "corner"))
    w.write("tri_chamber", mesh.tri_chamber, ("tri",))
    w.write("pivots", mesh.pivots, ("pivot",))
    w.write("control_points", mesh.control_points, ("point", "xyz"))
    w.write("control_nodes", mesh.control_nodes, ("point", "neighbor"))


def mesh_summary(mesh) -> dict:
    from .robot.geometry import REGIONS

    q = mesh.quality
    return {"nodes": len(mesh.nodes), "dof": mesh.n_dof, "tets": len(mesh.tets),
            "chamber_triangles": len(mesh.tris),
            "tets_per_region": {name: int((mesh.region == i).sum()) for i, name in enumerate(REGIONS)},
            "quality_min": float(q.min()) if len(q) else None,
            "quality_mean": float(q.mean()) if len(q) else None,
            "quality_below_0.1": int((q < 0.1).sum()) if len(q) else None}


def load_mesh(art: Artifact):
    from .robot.geometry import EelMesh

    return EelMesh(**{k: art.load(k) for k in ("nodes", "tets", "region", "tris", "tri_chamber", "pivots",
                                                "control_points", "control_nodes", "quality")})


def _run_calibration(store: ArtifactStore, job: Job, force: bool, log: Callable[[str], None]) -> None:
    from .config import IntegratorConfig
    from .robot.trials import build_simulator, calibrate_high_amplitude

    mesh_art = store.open(job.upstream["mesh"])
    mesh = load_mesh(mesh_art)
    geometry = MeshConfig.model_validate(mesh_art.config).geometry
    sim_cfg = SimulateConfig(material=job.config["material"], integrator=IntegratorConfig(rotation="polar"))
    sim = build_simulator(mesh, sim_cfg)
    try:
        result = calibrate_high_amplitude(sim, mesh, geometry, job.config["target_bend_deg"], log=log)
    except SimulationDiverged as exc:
        raise EelromError(f"calibration failed: {exc}") from None
    with store.writer(job.ref, config=job.config, upstream={"mesh": mesh_art.ref.key}, force=force) as w:
        w.write("history", np.array(result.pop("history")), ("iteration", "pressure_bend"))
        w.attrs["calibration"] = result


def amplitude_high(store: ArtifactStore, plan_or_job_config: dict, upstream: dict[str, ArtifactRef]) -> tuple[float, str]:
    """A_H (kPa) and where it came from."""
    a = plan_or_job_config["trials"]["amplitude_high"]
    if a != "auto":
        return float(a), "config"
    cal = store.open(upstream["calibration"])
    return float(cal.attrs["calibration"]["amplitude_high"]), f"calibration/{cal.ref.key}"


def _run_trial(store: ArtifactStore, job: Job, force: bool, log: Callable[[str], None]) -> None:
    from .robot.simulator import output_matrix
    from .robot.trials import build_simulator, trial_inputs, trial_parameters

    cfg = SimulateConfig.model_validate({k: v for k, v in job.config.items() if k != "trial"})
    trial = job.config["trial"]
    mesh_art = store.open(job.upstream["mesh"])
    mesh = load_mesh(mesh_art)
    a_high, source = amplitude_high(store, job.config, job.upstream)
    u_max = cfg.trials.umax_ratio * a_high
    if u_max > cfg.trials.pressure_limit:
        raise EelromError(f"u_max = {u_max:.4g} kPa (from A_H = {a_high:.4g} kPa) exceeds "
                          f"trials.pressure_limit = {cfg.trials.pressure_limit:g} kPa")
    steps, dt = cfg.steps, cfg.integrator.dt
    u = trial_inputs(trial, a_high, cfg.trials, steps, dt)
    sim = build_simulator(mesh, cfg)
    c_out = output_matrix(mesh.control_nodes, sim.model.n_dof)
    n = sim.model.n_dof
    x_neutral = sim.state.x.copy()
    chunk = 50
    t0 = time.perf_counter()
    with store.writer(job.ref, config=job.config,
                      upstream={k: r.key for k, r in job.upstream.items()}, force=force) as w:
        states = w.create("states", (n, steps + 1), np.float64, ("dof", "time"), chunks=(n, chunk))
        outputs = np.empty((c_out.shape[0], steps + 1))
        buf = np.empty((n, chunk))
        buf[:, 0] = x_neutral
        outputs[:, 0] = c_out @ x_neutral
        step_seconds = np.empty(steps)
        for k in range(steps):
            ts = time.perf_counter()
            try:
                s = sim.step(u[:, k])
            except SimulationDiverged as exc:
                raise SimulationDiverged(
                    f"trial {trial} diverged at {exc}; lower simulate.integrator.dt, refine the mesh "
                    f"or lower the amplitude (A_H = {a_high:.4g} kPa)") from None
            step_seconds[k] = time.perf_counter() - ts
            j = (k + 1) % chunk
            buf[:, j] = s.x
            outputs[:, k + 1] = c_out @ s.x
            if j == chunk - 1 or k + 1 == steps:
                start = (k + 1) - j
                states[:, start:k + 2] = buf[:, : j + 1]
                w.progress(k + 1, steps)
        f, pattern = trial_parameters(trial, cfg.trials)
        w.write("inputs", u, ("input", "time"))
        w.write("outputs", outputs, ("output", "time"))
        w.write("time", np.arange(steps + 1) * dt, ("time",))
        w.write("neutral_state", x_neutral, ("dof",))
        w.write("neutral_output", outputs[:, 0], ("output",))
        w.write("step_seconds", step_seconds, ("step",))
        w.attrs.update({
            "trial": trial, "frequency": f, "pattern": [str(p) for p in pattern],
            "amplitude_high": a_high, "amplitude_high_source": source, "u_max": u_max,
            "solver": sim.solver.stats.as_dict(),
            "meta": {"simulate_seconds": time.perf_counter() - t0, "n_dof": n},
        })


def centered_trial(art: Artifact, states: bool = True) -> dict[str, np.ndarray]:
    """A trial's data about the neutral configuration: states (n, K), inputs (m, K), outputs (p, K)."""
    out = {"inputs": art.load("inputs"),
           "outputs": art.load("outputs") - art.load("neutral_output")[:, None]}
    if states:
        out["states"] = art.load("states") - art.load("neutral_state")[:, None]
    return out


def _run_pod(store: ArtifactStore, job: Job, force: bool, log: Callable[[str], None]) -> None:
    from .rom.basis import pod_basis

    arts = [store.open(job.upstream[f"trial{t}"]) for t in job.config["trials"]]
    loaders = [lambda a=a: centered_trial(a)["states"] for a in arts]
    basis = pod_basis(loaders, job.config["rank"], job.config["per_trial_rank"])
    with store.writer(job.ref, config=job.config, upstream={k: r.key for k, r in job.upstream.items()},
                      force=force) as w:
        w.write("vectors", basis.vectors, ("dof", "mode"))
        w.write("values", basis.values, ("mode",))


def _run_train(store: ArtifactStore, job: Job, force: bool, log: Callable[[str], None]) -> None:
    from .estimation import input_span
    from .rom import fit_dmdc, fit_era, fit_lopinf
    from .rom.basis import PODBasis

    cfg = job.config
    method, r, opts = cfg["method"], cfg["r"], cfg["options"]
    arts = [store.open(job.upstream[f"trial{t}"]) for t in cfg["trials"]]
    data = [centered_trial(a, states=False) for a in arts]
    # states are loaded one trial at a time, when a fit projects them
    states = [lambda a=a: centered_trial(a)["states"] for a in arts]
    dt = float(arts[0].load("time")[1] - arts[0].load("time")[0])
    us, ys = [d["inputs"] for d in data], [d["outputs"] for d in data]
    basis = None
    if "pod" in job.upstream:
        pod = store.open(job.upstream["pod"])
        basis = PODBasis(pod.load("vectors"), pod.load("values"))
    t0 = time.perf_counter()
    try:
        if method == "lopinf":
            rom = fit_lopinf(states, us, ys, dt=dt, r=r, basis=basis, eps=opts["eps"],
                             tol=opts["tol"], max_iterations=opts["max_iterations"])
        elif method == "dmdc":
            rom = fit_dmdc(states, us, ys, r=r, q=opts["q"], dt=dt, basis=basis, snapshots=opts["snapshots"])
        else:
            rom = fit_era(us, ys, r=r, dt=dt, hankel_size=opts["hankel_size"], order=opts["order"],
                          markov=opts["markov"], ridge=opts["ridge"])
    except ValueError as exc:
        raise EelromError(f"{method} r = {r} on trials {cfg['trials']}: {exc}") from None
    seconds = time.perf_counter() - t0
    k = input_span(us).shape[1]
    log(f"{method} r = {r} on trials {cfg['trials']}: the training inputs span {k} input directions (of "
        f"{us[0].shape[0]} channels); the ROM learns no response to inputs outside them")
    write_rom(store, job, rom, force, {"train_seconds": seconds, "input_span_rank": k})


def write_rom(store: ArtifactStore, job: Job, rom, force: bool, meta: dict) -> None:
    with store.writer(job.ref, config=job.config, upstream={k: r.key for k, r in job.upstream.items()},
                      force=force) as w:
        w.write("A", rom.A, ("state", "state_in"))
        w.write("B", rom.B, ("state", "input"))
        w.write("C", rom.C, ("output", "state"))
        w.write("D", rom.D, ("output", "input"))
        w.attrs.update({"method": rom.method, "r": rom.r, "dt": rom.dt, "trials": job.config["trials"],
                        "rom": rom.metadata, "meta": meta})


def load_rom(art: Artifact):
    from .rom import LinearROM

    return LinearROM(art.load("A"), art.load("B"), art.load("C"), art.load("D"), art.attrs["dt"],
                     art.attrs["method"], {**art.attrs.get("rom", {}), "trials": art.attrs["trials"],
                                           "key": art.ref.key})


def _run_estimate(store: ArtifactStore, job: Job, force: bool, log: Callable[[str], None]) -> None:
    from .estimation import closed_loop, input_span, kalman_gain, luenberger_gain, open_loop, outside_fraction
    from .estimation.evaluate import pointwise_error, relative_error
    from .estimation.observer import default_poles

    cfg = job.config
    rom_art = store.open(job.upstream["rom"])
    rom = load_rom(rom_art)
    tests = cfg["test_trials"]
    arts = [store.open(job.upstream[f"trial{t}"]) for t in tests]
    train_arts = training_trials(store, rom_art)
    _check_same_dataset(rom_art, train_arts, arts)
    span = input_span(a.load("inputs") for a in train_arts)
    gain, note = None, ""
    if "closed" in cfg["laws"]:
        try:
            if cfg["observer"] == "kalman":
                gain = kalman_gain(rom, cfg["process_noise"], cfg["measurement_noise"])
            else:
                gain = luenberger_gain(rom, default_poles(rom.r, *cfg["poles"]))
        except EelromError as exc:
            note = str(exc)  # recorded; the closed-loop errors are NaN for this ROM
    e_y = np.full((len(cfg["laws"]), len(tests)), np.nan)
    per_point = np.full((len(cfg["laws"]), len(tests), rom.p // 2), np.nan)
    outside = np.array([outside_fraction(a.load("inputs"), span) for a in arts])
    with np.errstate(over="ignore", invalid="ignore"):  # unstable ROMs overflow open loop: e_y = inf is a result
        for j, art in enumerate(arts):
            d = centered_trial(art, states=False)
            for i, law in enumerate(cfg["laws"]):
                if law == "open":
                    est = open_loop(rom, d["inputs"])
                elif gain is not None:
                    est = closed_loop(rom, d["inputs"], d["outputs"], gain)
                else:
                    continue
                e_y[i, j] = relative_error(d["outputs"], est)
                per_point[i, j] = pointwise_error(d["outputs"], est)
    with store.writer(job.ref, config=cfg, upstream={k: r.key for k, r in job.upstream.items()}, force=force) as w:
        w.write("test_trials", np.array(tests), ("trial",))
        w.write("e_y", e_y, ("law", "trial"))
        w.write("e_y_point", per_point, ("law", "trial", "point"))
        w.write("input_outside", outside, ("trial",))
        w.attrs.update({"method": rom.method, "r": rom.r, "trials": rom_art.attrs["trials"], "laws": cfg["laws"],
                        "rom_key": rom_art.ref.key, "observer_note": note, "input_span_rank": int(span.shape[1])})


def _dataset_identity(art: Artifact) -> str:
    """What makes trials of one dataset: the simulate config without the trial number, and its upstream keys."""
    from .config import canonical_json

    return canonical_json({"config": {k: v for k, v in art.config.items() if k != "trial"},
                           "upstream": art.attrs.get("upstream", {})})


def training_trials(store: ArtifactStore, rom_art: Artifact) -> list[Artifact]:
    """The simulate artifacts a ROM was trained on, in its training order."""
    return [store.open(ArtifactRef("simulate", rom_art.upstream_key(f"trial{t}"), "eelrom simulate"))
            for t in rom_art.attrs["trials"]]


def _check_same_dataset(rom_art: Artifact, train_arts: list[Artifact], test_arts: list[Artifact]) -> None:
    """Refuse to test a ROM on trials of another dataset, or on its own training trials."""
    train_keys = [a.ref.key for a in train_arts]
    ident = {_dataset_identity(a) for a in train_arts}
    for a in test_arts:
        if a.ref.key in train_keys:
            raise EelromError(f"ROM {rom_art.ref.key} was trained on trial {a.attrs['trial']}; it is not a test trial")
        if _dataset_identity(a) not in ident:
            raise EelromError(f"ROM {rom_art.ref.key} was trained on another dataset (mesh or simulation config) "
                              f"than trial {a.attrs['trial']} ({a.ref.key}); retrain it on this dataset")


def _estimate_rows(arts: list[Artifact]) -> list[dict]:
    from .estimation import coverage

    rows = []
    for art in arts:
        e, outside = art.load("e_y"), art.load("input_outside")
        for i, law in enumerate(art.attrs["laws"]):
            for j, t in enumerate(art.load("test_trials")):
                rows.append({"method": art.attrs["method"], "r": art.attrs["r"], "trials": art.attrs["trials"],
                             "law": law, "test_trial": int(t), "e_y": float(e[i, j]),
                             "input_outside": float(outside[j]), "inputs": coverage(outside[j]), "key": art.ref.key})
    return rows


def estimation_rows(plan: Plan, store: ArtifactStore) -> list[dict]:
    """One row per (ROM, law, test trial) over the complete estimate artifacts of a plan."""
    return _estimate_rows([store.open(j.ref) for j in stage_jobs(plan, "estimate")["estimate"] if store.exists(j.ref)])


def _run_estimate_table(store: ArtifactStore, job: Job, force: bool, log: Callable[[str], None]) -> None:
    """The whole estimation study as one table: columns (row,) that xarray opens as a Dataset."""
    rows = _estimate_rows([store.open(r) for r in job.upstream.values()])
    with store.writer(job.ref, config=job.config, upstream={k: r.key for k, r in job.upstream.items()},
                      force=force) as w:
        w.write("method", np.array([r["method"] for r in rows]), ("row",))
        w.write("r", np.array([r["r"] for r in rows]), ("row",))
        w.write("training_trials", np.array([",".join(map(str, r["trials"])) for r in rows]), ("row",))
        w.write("n_training_trials", np.array([len(r["trials"]) for r in rows]), ("row",))
        w.write("test_trial", np.array([r["test_trial"] for r in rows]), ("row",))
        w.write("law", np.array([r["law"] for r in rows]), ("row",))
        w.write("e_y", np.array([r["e_y"] for r in rows]), ("row",))
        w.write("input_outside", np.array([r["input_outside"] for r in rows]), ("row",))
        w.write("estimate_key", np.array([r["key"] for r in rows]), ("row",))
        w.attrs["summary"] = estimation_summary(rows)


def estimation_summary(rows: list[dict], inputs: str | None = None) -> list[dict]:
    """Mean and standard deviation of e_y per (method, number of training trials, r, law).

    ``inputs='inside'`` or ``'outside'`` keeps only the test trials whose inputs lie inside
    (or outside) the span of their ROM's training inputs (:func:`eelrom.estimation.coverage`).
    """
    if inputs not in (None, "inside", "outside"):
        raise ValueError(f"inputs must be None, 'inside' or 'outside', got {inputs!r}")
    groups: dict[tuple, list[float]] = {}
    for row in rows:
        if inputs in (None, row["inputs"]):
            groups.setdefault((row["method"], len(row["trials"]), row["r"], row["law"]), []).append(row["e_y"])
    out = []
    for (method, n, r, law), vals in sorted(groups.items()):
        v = np.array(vals)
        out.append({"method": method, "n_trials": n, "r": r, "law": law, "mean": float(np.nanmean(v)),
                    "std": float(np.nanstd(v)), "count": int(np.isfinite(v).sum())})
    return out


class FullOrderPlant:
    """The simulated robot as a plant of the closed loop: centered outputs, one FEM step per input."""

    def __init__(self, sim, c_out, y_neutral):
        self.sim, self.c_out, self.y_neutral = sim, c_out, y_neutral

    def output(self) -> np.ndarray:
        return self.c_out @ self.sim.state.x - self.y_neutral

    def step(self, u: np.ndarray) -> None:
        self.sim.step(u)


def control_reference(spec: dict, store: ArtifactStore, job: Job, n: int, dt: float, geometry) -> np.ndarray:
    """The centered reference (p, n) of a control run.

    A feasible reference is its trial's centered outputs. Bio and physical references are
    centered on the straight body at rest (:func:`references.rest_outputs`), i.e. they are
    the displacement the gait asks of each point. They are not centered on the mesh's neutral
    output: its control points sit up to 3 mm off the midline in z, an artifact of averaging an
    unstructured mesh's nodes, which a controller would then be asked to undo.
    """
    from .control import references as refs

    if spec["kind"] == "feasible":
        y = centered_trial(store.open(job.upstream["reference"]), states=False)["outputs"]
        if y.shape[1] < n:  # hold the last sample beyond the trial's end
            y = np.concatenate([y, np.repeat(y[:, -1:], n - y.shape[1], axis=1)], axis=1)
        return y[:, :n]
    body = refs.BodyPlan.from_geometry(geometry)
    if spec["kind"] == "bio":
        y = refs.bio_reference(n, dt, amplitude=spec["amplitude"], alpha=spec["alpha"], frequency=spec["frequency"],
                               wavenumber=spec["wavenumber"], length=geometry.length,
                               wavenumber_unit=spec["wavenumber_unit"])
    elif spec["kind"] == "physical":
        y = refs.physical_reference(n, dt, wavenumber=spec["wavenumber"], profile=spec["profile"],
                                    frequency=spec["frequency"], lag=spec["lag"], body=body)
    else:
        y = refs.load_marker_csv(spec["path"], n, dt, body)
    return y - refs.rest_outputs(geometry.length, y.shape[0] // 2)[:, None]


def control_weights(cfg: dict, kind: str, p: int) -> np.ndarray:
    """Diagonal output weights: c_z on z (equal) or on the 10 posterior z (posterior); none on x."""
    w = np.zeros(p)
    n_pts = p // 2
    if cfg["weighting"] == "posterior":
        w[2 * np.arange(n_pts - 10, n_pts) + 1] = cfg["posterior_weight"]
    else:
        w[1::2] = cfg["output_weight"]
    if kind.startswith("physical"):
        w[[1, 3]] = 0.0  # the two anterior points are clamped on the physical robot
    return w


def _run_control(store: ArtifactStore, job: Job, force: bool, log: Callable[[str], None]) -> None:
    from .control import MPC
    from .control.loop import run_closed_loop
    from .control.metrics import last_seconds, pointwise_rms_error, pointwise_tracking_error, tracking_error
    from .estimation import luenberger_gain
    from .estimation.observer import default_poles
    from .robot.simulator import output_matrix
    from .robot.trials import build_simulator

    cfg, spec, mpc_cfg = job.config, job.config["reference"], job.config["mpc"]
    rom = load_rom(store.open(job.upstream["rom"]))
    data = store.open(job.upstream["dataset"])
    sim_cfg = SimulateConfig.model_validate({k: v for k, v in data.config.items() if k != "trial"})
    mesh_art = store.open(job.upstream["mesh"])
    mesh = load_mesh(mesh_art)
    geometry = MeshConfig.model_validate(mesh_art.config).geometry
    y_neutral = data.load("neutral_output")
    a_high, u_max = float(data.attrs["amplitude_high"]), float(data.attrs["u_max"])
    steps, horizon, dt = mpc_cfg["steps"], mpc_cfg["horizon"], sim_cfg.integrator.dt
    reference = control_reference(spec, store, job, steps + horizon + 1, dt, geometry)
    scale = (mpc_cfg["study_input_scale"] / a_high) ** 2  # the study's weights are on inputs where A_H = 0.08
    weights = control_weights(mpc_cfg, spec["kind"], rom.p)
    t0 = time.perf_counter()
    try:
        gain = luenberger_gain(rom, default_poles(rom.r, *mpc_cfg["poles"]))
        mpc = MPC(rom, horizon=horizon, output_weights=weights, input_weight=mpc_cfg["input_weight"] * scale,
                  rate_weight=mpc_cfg["rate_weight"] * scale, u_max=u_max)
    except EelromError as exc:  # this ROM gives no controller: a recorded result of the sweep
        log(f"control {cfg['controller']}: no controller: {exc}")
        with store.writer(job.ref, config=cfg, upstream={k: r.key for k, r in job.upstream.items()},
                          force=force) as w:
            w.write("reference", reference[:, : steps + 1], ("output", "time"))
            w.attrs.update({"e_r": float("nan"), "e_r_point": [float("nan")] * (rom.p // 2),
                            "e_rms_point": [float("nan")] * (rom.p // 2), "failures": 0, "diverged_at": None,
                            "controller_error": str(exc), "synthetic_reference": spec["kind"] == "physical",
                            "controller": cfg["controller"], "reference_spec": spec, "u_max": u_max})
        return
    setup = time.perf_counter() - t0
    sim = build_simulator(mesh, sim_cfg)
    plant = FullOrderPlant(sim, output_matrix(mesh.control_nodes, sim.model.n_dof), y_neutral)
    # the artifact is open (as a temporary) while the loop runs, so `eelrom status` shows how far it is
    with store.writer(job.ref, config=cfg, upstream={k: r.key for k, r in job.upstream.items()}, force=force) as w:
        def progress(k: int) -> None:
            if (k + 1) % 20 == 0:
                w.progress(k + 1, steps)
            if (k + 1) % 100 == 0:
                log(f"control step {k + 1}/{steps}")

        logd = run_closed_loop(plant, mpc, gain, reference, steps, progress=progress,
                               disturbance_gain=mpc_cfg["disturbance_gain"])
        if logd.diverged_at is not None:
            log(f"control {cfg['controller']} on {spec}: the robot diverged at step {logd.diverged_at}")
        ref = reference[:, : steps + 1]
        scored = slice(None) if spec["kind"] == "feasible" else last_seconds(steps + 1, dt)
        points = list(range(2, rom.p // 2)) if spec["kind"].startswith("physical") else None
        # a diverged run scores NaN (the report shows where it diverged)
        metrics = {"e_r": tracking_error(ref, logd.outputs, points=points, window=scored),
                   "e_r_point": pointwise_tracking_error(ref, logd.outputs, window=scored).tolist(),
                   "e_rms_point": pointwise_rms_error(ref, logd.outputs, window=scored).tolist(),
                   "diverged_at": logd.diverged_at, "divergence": logd.divergence}
        w.write("outputs", logd.outputs, ("output", "time"))
        w.write("reference", ref, ("output", "time"))
        w.write("inputs", logd.inputs, ("input", "step"))
        w.write("estimates", logd.estimates, ("state", "time"))
        w.write("solve_seconds", logd.solve_seconds, ("step",))
        w.write("status", logd.status, ("step",))
        w.attrs.update({**metrics, "failures": int(mpc.stats.failures), "synthetic_reference": spec["kind"] == "physical",
                        "controller": cfg["controller"], "reference_spec": spec, "u_max": u_max,
                        "weights_scale": scale,
                        "meta": {"mpc_setup_seconds": setup, "loop_seconds": time.perf_counter() - t0,
                                 "qp_iterations": mpc.qp.iterations, "qp_fallbacks": mpc.qp.fallbacks,
                                 "plant_solver": sim.solver.stats.as_dict()}})


RUNNERS = {"mesh": _run_mesh, "calibration": _run_calibration, "simulate": _run_trial, "pod": _run_pod,
           "train": _run_train, "estimate": _run_estimate, "estimate_table": _run_estimate_table,
           "control": _run_control}


def execute_job(store_root: str, job: Job, force: bool, quiet: bool = True) -> str:
    """Make one artifact unless it is complete; returns 'computed' or 'skipped'. Runs on workers."""
    store = ArtifactStore(store_root)
    if store.exists(job.ref) and not force:
        return "skipped"
    for name, ref in job.upstream.items():
        if not store.exists(ref):
            store.open(ref)  # raises a MissingArtifactError naming the command
    store.job_started = time.time()
    RUNNERS[job.ref.stage](store, job, force, (lambda s: None) if quiet else print)
    return "computed"


def run_jobs(store: ArtifactStore, jobs: list[Job], executor: Executor, force: bool, description: str,
             quiet: bool) -> RunSummary:
    summary = RunSummary(jobs[0].ref.stage if jobs else description)
    todo = [j for j in jobs if force or not store.exists(j.ref)]
    summary.skipped = [j.ref.key for j in jobs if j not in todo]
    if todo:
        executor.check_shared_path(store.root)
        results = executor.map(execute_job, [(str(store.root), j, force, quiet or executor.kind != "sequential")
                                             for j in todo], description)
        summary.computed = [j.ref.key for j, r in zip(todo, results) if r == "computed"]
        summary.skipped += [j.ref.key for j, r in zip(todo, results) if r == "skipped"]
    return summary


def run_stage(stage: str, plan: Plan, store: ArtifactStore, executor: Executor, force: bool = False,
              quiet: bool = False) -> list[RunSummary]:
    """Run one CLI stage; its upstream artifacts must exist (the error names the command that makes them)."""
    jobs = stage_jobs(plan, stage)
    labels = {"mesh": "mesh", "calibration": "calibration", "simulate": "trials", "pod": "POD bases",
              "train": "ROMs", "estimate": "estimation", "estimate_table": "table", "control": "control runs"}
    if stage == "simulate":
        _require(store, mesh_jobs(plan))
    if stage in ("train", "control"):
        needed = {r.key: r for j in jobs["pod"] + jobs["train"] for r in j.upstream.values() if r.stage == "simulate"}
        _require_refs(store, list(needed.values()))
    if stage == "estimate":
        _require(store, train_jobs(plan)[1])
    out = []
    for name, group in jobs.items():
        if group or name == stage:
            # `control --force` reruns the loops, not the ROMs they use
            out.append(run_jobs(store, group, executor, force and (stage != "control" or name == "control"),
                                labels[name], quiet))
    return out


def _require(store: ArtifactStore, jobs: list[Job]) -> None:
    _require_refs(store, [j.ref for j in jobs])


def _require_refs(store: ArtifactStore, refs: list[ArtifactRef]) -> None:
    for ref in refs:
        store.open(ref)


def available_stages() -> tuple[str, ...]:
    return ("mesh", "simulate", "train", "estimate", "control")


def run_plan(plan: Plan, store: ArtifactStore, executor: Executor, force: bool = False,
             quiet: bool = False) -> list[RunSummary]:
    out = []
    for stage in available_stages():
        out += run_stage(stage, plan, store, executor, force, quiet)
    return out


def job_seconds(art: Artifact) -> float:
    """Wall time (s) of the job that made ``art``.

    ``meta.seconds`` spans the whole job since eelrom sets ``store.job_started``; earlier
    artifacts timed only their writing there, so the stage's own timers (a control
    run's ``loop_seconds``, a trial's ``simulate_seconds``, a fit's ``train_seconds``)
    count where larger.
    """
    meta = art.attrs.get("meta", {})
    return max(float(meta.get(k) or 0.0) for k in ("seconds", "loop_seconds", "simulate_seconds", "train_seconds"))


def stage_progress(plan: Plan, store: ArtifactStore) -> list[dict]:
    """Per artifact kind of the plan, in pipeline order: counts of complete, partial and missing
    artifacts, the job seconds of the complete ones (total and median), and ``running``: the
    fraction done of each partial artifact whose job records its progress (sorted)."""
    out: dict[str, dict] = {}
    for name, key, state in plan_status(plan, store):
        row = out.setdefault(name, {"stage": name, "complete": 0, "partial": 0, "missing": 0, "seconds": [],
                                    "running": [], "invalid": ""})
        if state.startswith("invalid"):
            row["invalid"] = state
            continue
        row[state] += 1
        if state == "complete":
            row["seconds"].append(job_seconds(store.open(ArtifactRef(name, key))))
        elif state == "partial" and (frac := store.progress(ArtifactRef(name, key))) is not None:
            row["running"].append(frac)
    for row in out.values():
        row["running"].sort()
    for row in out.values():
        secs = row.pop("seconds")
        row["total_seconds"] = float(np.sum(secs)) if secs else 0.0
        row["median_seconds"] = float(np.median(secs)) if secs else None
    return list(out.values())


def plan_status(plan: Plan, store: ArtifactStore) -> list[tuple[str, str, str]]:
    """(stage, key, state) for every artifact of the plan; state: complete | partial | missing.

    A stage whose jobs cannot be formed (e.g. its sweep needs trials the dataset lacks)
    gets one row with key '-' and the reason, so status always answers.
    """
    rows, seen = [], set()
    for stage in available_stages():
        try:
            groups = stage_jobs(plan, stage)
        except EelromError as exc:
            rows.append((stage, "-", f"invalid: {exc}"))
            continue
        for name, jobs in groups.items():
            for j in jobs:
                if j.ref in seen:
                    continue
                seen.add(j.ref)
                state = "complete" if store.exists(j.ref) else ("partial" if store.partial(j.ref) else "missing")
                rows.append((name, j.ref.key, state))
    return rows
