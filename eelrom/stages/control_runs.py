"""Runner of the control stage: the FEM robot in closed loop with an observer and a ROM-based MPC."""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from ..config import ControlConfig, MeshConfig, PlantConfig, SimulateConfig
from ..errors import EelromError, NumericalFailure
from ..rom.base import LinearROM
from ..store import ArtifactStore
from .jobs import Job
from .train_estimate import load_rom
from .mesh_simulate import centered_trial, load_mesh


class FullOrderPlant:
    """The simulated robot as a plant of the closed loop: centered outputs, one FEM step per input."""

    def __init__(self, sim, c_out, y_neutral):
        self.sim, self.c_out, self.y_neutral = sim, c_out, y_neutral

    def output(self) -> np.ndarray:
        return self.c_out @ self.sim.state.x - self.y_neutral

    def step(self, u: np.ndarray) -> None:
        self.sim.step(u)


def control_reference(spec: dict, store: ArtifactStore, job: Job, n: int, dt: float, geometry,
                      robot=None) -> np.ndarray:
    """The centered reference (p, n) of a control run.

    A feasible reference is its trial's centered outputs. Bio and physical references are
    centered on the straight body at rest (:func:`references.neutral_output`), i.e. they are
    the displacement the gait asks of each point. They are not centered on the mesh's neutral
    output: its control points sit up to 3 mm off the midline in z, an artifact of averaging an
    unstructured mesh's nodes, which a controller would then be asked to undo.

    ``robot`` = (output points (P, 3) at rest, tracked axis index, output axes) of a robot file's
    robot: the gait runs along its chain of points (the study's body plan scaled to the chain's
    length, :func:`references.on_robot_points`); None: the parametric eel of ``geometry``.
    """
    from ..control import references as refs

    if spec["kind"] == "feasible":
        y = centered_trial(store.open(job.upstream["reference"]), states=False)["outputs"]
        if y.shape[1] < n:  # hold the last sample beyond the trial's end
            y = np.concatenate([y, np.repeat(y[:, -1:], n - y.shape[1], axis=1)], axis=1)
        return y[:, :n]
    if robot is None:
        s, length, body = None, geometry.length, refs.BodyPlan.from_geometry(geometry)
    else:
        s = refs.chain_axis(robot[0])[1]
        length = float(s[-1])
        body = refs.BodyPlan().scaled(length)
    if spec["kind"] == "bio":
        y = refs.bio_reference(n, dt, amplitude=spec["amplitude"], alpha=spec["alpha"], frequency=spec["frequency"],
                               wavenumber=spec["wavenumber"], length=length,
                               wavenumber_unit=spec["wavenumber_unit"], s_points=s)
    elif spec["kind"] == "physical":
        y = refs.physical_reference(n, dt, wavenumber=spec["wavenumber"], profile=spec["profile"],
                                    frequency=spec["frequency"], lag=spec["lag"], body=body, s_points=s)
    elif robot is None:
        y = refs.load_marker_csv(spec["path"], n, dt, body)
    else:
        raise EelromError("marker CSV references hold the eel's three segment markers; a robot file's robot "
                          "tracks bio, physical or feasible references")
    if robot is not None:
        return refs.on_robot_points(y, robot[0], robot[1], robot[2])
    return y - refs.neutral_output(geometry.length, y.shape[0] // 2)[:, None]


def control_weights(c: ControlConfig, kind: str, p: int, layout: tuple[int, int] = (1, 2)) -> np.ndarray:
    """Diagonal output weights (p,): ``c.output_weight`` on the tracked coordinate of every point
    (``c.weighting`` equal) or ``c.posterior_weight`` on that of the last 10 points (posterior); none
    on the other coordinates. ``layout`` is (position of the tracked coordinate within a point,
    coordinates per point): the eel's z of (x, z).

    Returns
    -------
    (p,) ndarray
    """
    coord, n = layout
    w = np.zeros(p)
    n_pts = p // n
    if c.weighting == "posterior":
        w[n * np.arange(max(n_pts - 10, 0), n_pts) + coord] = c.posterior_weight
    else:
        w[coord::n] = c.output_weight
    if kind.startswith("physical"):
        w[[coord, n + coord]] = 0.0  # the two anterior points are clamped on the physical robot
    return w


def tracked_layout(mesh, axis: str) -> tuple[int, int]:
    """(position of ``axis`` among a point's output coordinates, coordinates per point)."""
    axes = [int(a) for a in mesh.output_axes]
    index = "xyz".index(axis)
    if index not in axes:
        raise EelromError(f"control.tracked_axis = {axis} is not an output of this robot (outputs: "
                          f"{', '.join('xyz'[a] for a in axes)})")
    return axes.index(index), len(axes)


@dataclass
class ControlProblem:
    """What a control run needs besides the plant: its ROM, reference, weights and input bound.

    Attributes
    ----------
    rom : the controller's LinearROM
    reference : (p, steps + horizon + 1) centered reference
    weights : (p,) output weights
    layout : (position of the tracked coordinate within a point, coordinates per point)
    input_pairs : (k, 2) antagonistic input pairs
    input_lower : (m,) lowest pressure of each input (-inf: -u_max)
    input_weight : c_u on the inputs (kPa^-2)
    rate_weight : c_du on the inputs (kPa^-2)
    u_max : input bound (kPa)
    kind : the reference's kind (feasible, bio, physical, physical_csv)
    steps : the run's steps
    settings : the job's control settings (observer, MPC, guard)
    notes : what was done to the ROM before control (``stabilized``: the radius before and after) and
        what was measured of it (``training_e_y``: :func:`training_fit`; ``output_spread``)
    """

    rom: LinearROM
    reference: np.ndarray
    weights: np.ndarray
    layout: tuple[int, int]
    input_pairs: np.ndarray
    input_lower: np.ndarray
    input_weight: float
    rate_weight: float
    u_max: float
    kind: str = "feasible"
    steps: int = 0
    settings: ControlConfig = field(default_factory=ControlConfig)
    notes: dict = field(default_factory=dict)

    def controller(self, neutral_output=None, weights_factor: float = 1.0):
        """The :class:`~eelrom.control.Controller` of :attr:`settings` on this ROM: observer gain, MPC,
        disturbance model, harm guard and reference. ``neutral_output`` (p,) is subtracted from every
        measurement (None: the plant sends centered outputs); ``weights_factor`` multiplies the input and
        rate weights.

        Returns
        -------
        Controller

        Raises
        ------
        EelromError
            When this ROM gives no controller (the message says why).
        """
        from ..control import MPC, Controller
        from ..control.guard import HarmGuard

        c = self.settings

        def mpc_of(factor: float) -> MPC:
            return MPC(self.rom, horizon=c.horizon, output_weights=self.weights,
                       input_weight=self.input_weight * factor, rate_weight=self.rate_weight * factor,
                       u_max=self.u_max, input_pairs=self.input_pairs, u_min=self.input_lower)

        steps = int(round(c.guard_window / self.rom.dt))
        # a step's reference energy counts as at least a tenth of the reference's mean
        floor = 0.1 * float(np.mean(self.weights @ self.reference ** 2))
        fit = self.notes.get("training_e_y", 0.0)
        start = guard_start_factor(c, float("inf") if fit is None else fit)
        guard = HarmGuard(self.weights, steps, floor=floor, start_factor=start) if steps else None
        gain, disturbance, filter_gain = self.estimator()
        mpcs: dict[float, MPC] = {}  # one MPC per factor the guard switches to

        def backed_off(factor: float) -> MPC:
            if factor not in mpcs:
                mpcs[factor] = mpc_of(weights_factor * factor)
            return mpcs[factor]

        return Controller(backed_off(guard.factor if guard else 1.0), gain, self.reference,
                          neutral_output=neutral_output, disturbance=disturbance,
                          previous_input=c.previous_input, observer_timing=c.observer_timing,
                          filter_gain=filter_gain, guard=guard, backed_off=backed_off)

    def estimator(self):
        """The observer gain and the output-disturbance model of :attr:`settings`: the Luenberger gain beside
        the disturbance's own gain, or both from one Kalman estimator with its filter gain.

        Returns
        -------
        (gain (r, p), OutputDisturbance, filter gain (r + p n, p) or None)
        """
        from ..control.disturbance import OutputDisturbance, joint_kalman_gains, reference_frequency
        from ..estimation import luenberger_gain
        from ..estimation.observer import default_poles

        c, frequency = self.settings, None
        if c.disturbance_model == "periodic":
            frequency = reference_frequency(self.reference[self.weights > 0], self.rom.dt)
        if c.observer == "luenberger":
            gain = luenberger_gain(self.rom, default_poles(self.rom.r, *c.poles))
            return gain, OutputDisturbance(self.rom.p, c.disturbance_gain, frequency, self.rom.dt), None
        noise = c.kalman
        disturbance = OutputDisturbance(self.rom.p, 0.0, frequency, self.rom.dt, decay=noise.decay)
        gain, _, filter_gain = joint_kalman_gains(self.rom, disturbance, noise.input_noise * self.u_max,
                                                  noise.disturbance_noise, noise.measurement_noise)
        return gain, disturbance, filter_gain

    def backed_off_controller(self, neutral_output=None):
        """:meth:`controller`, with input and rate weights raised tenfold (at most four times) while the
        controller's own closed-loop prediction says it may do harm on a feasible reference: its ROM as
        the plant, with the inputs applied 0, 1 and 2 steps late (a delay margin), tracks with
        ``e_r >= settings.back_off_threshold`` in any of the three. Without ``settings.back_off``,
        or on other references, as built.

        Returns
        -------
        (Controller, dict)
            The controller, its ``weights_factor``, and ``predicted_e_r`` (the worst of the three
            predictions; None where nothing was predicted).
        """
        from ..control.loop import LinearPlant, run_loop
        from ..control.metrics import tracking_error
        from ..control.rig import Rig, RigModel

        factor = 1.0
        while True:
            ctl = self.controller(neutral_output, factor)
            if not self.settings.back_off or self.kind != "feasible" or not self.steps:
                return ctl, {"weights_factor": factor, "predicted_e_r": None}
            offset, ctl.neutral_output = ctl.neutral_output, np.zeros(self.rom.p)  # the ROM's outputs are centered
            worst = 0.0
            for delay in (0, 1, 2):
                plant = Rig(LinearPlant(self.rom), RigModel(input_delay=delay), self.rom.dt, self.rom.m)
                log = run_loop(plant, ctl, self.steps)
                e_r = tracking_error(self.reference[:, : self.steps + 1], log.outputs, layout=self.layout)
                worst = max(worst, e_r) if np.isfinite(e_r) else np.inf
            ctl.neutral_output = offset
            if worst < self.settings.back_off_threshold or factor >= 1e4:
                ctl.reset()
                ctl.mpc.stats = type(ctl.mpc.stats)()  # the predictions' solves are not the run's
                return ctl, {"weights_factor": factor, "predicted_e_r": float(worst)}
            factor *= 10.0


def dataset_sim_config(data) -> SimulateConfig:
    """The simulate settings a trial artifact was made with."""
    return SimulateConfig.model_validate({k: v for k, v in data.config.items() if k != "trial"})


def control_problem(store: ArtifactStore, job: Job) -> ControlProblem:
    """The :class:`ControlProblem` of a control job, from its upstream artifacts."""
    from ..rom.stabilize import spectral_radius, stabilize

    spec, c = job.config["reference"], ControlConfig.model_validate(job.config["mpc"])
    rom = load_rom(store.open(job.upstream["rom"]))
    notes = {}
    limit = c.max_spectral_radius
    training = [centered_trial(store.open(ref), states=False) for name, ref in sorted(job.upstream.items())
                if name.startswith("training")]
    if limit is not None and spectral_radius(rom.A) > 1.0:  # an unstable fit; a marginal mode (a pivot) is kept
        rom = stabilize(rom, [t["inputs"] for t in training], [t["outputs"] for t in training], limit)
        notes["stabilized"] = rom.metadata["stabilized"]
    fit = training_fit(rom, training)
    notes["training_e_y"] = fit if np.isfinite(fit) else None  # None: no observer follows its training trials
    data = store.open(job.upstream["dataset"])
    if "mesh" not in job.upstream:
        return _recorded_problem(store, job, c, rom, training, float(data.config["dt"]), notes)
    dt = dataset_sim_config(data).integrator.dt
    mesh_art = store.open(job.upstream["mesh"])
    mesh_cfg = MeshConfig.model_validate(mesh_art.config)
    mesh = load_mesh(mesh_art)
    layout = tracked_layout(mesh, c.tracked_axis)
    robot = None
    if mesh_cfg.robot is not None and spec["kind"] != "feasible":
        if len(mesh.output_points) < 3:
            raise EelromError(f"{spec['kind']} references travel along a chain of output points and this robot "
                              f"has {len(mesh.output_points)}; give it a centerline of at least 3 (outputs.centerline)")
        robot = (mesh.output_points, "xyz".index(c.tracked_axis), [int(a) for a in mesh.output_axes])
    reference = control_reference(spec, store, job, c.steps + c.horizon + 1, dt, mesh_cfg.geometry, robot)
    u_max = float(data.attrs["u_max"])
    if c.weights == "relative":
        weighted, c_u, c_du = relative_weights(c, training, layout, u_max, notes)
    else:  # the study's weights are on inputs where A_H = 0.08
        scale = (c.study_input_scale / float(data.attrs["amplitude_high"])) ** 2
        weighted, c_u, c_du = c, c.input_weight * scale, c.rate_weight * scale
    return ControlProblem(rom, reference, control_weights(weighted, spec["kind"], rom.p, layout), layout,
                          mesh.input_pairs, mesh.input_lower, c_u, c_du, u_max, spec["kind"], c.steps, c, notes)


def relative_weights(c: ControlConfig, training: list[dict], layout: tuple[int, int], u_max: float,
                     notes: dict) -> tuple[ControlConfig, float, float]:
    """The same rule for any robot: the tracked outputs weighted by their spread over the training
    trials (RMS, recorded in ``notes["output_spread"]``), the inputs by ``u_max``.

    Returns
    -------
    (ControlConfig, float, float)
        ``c`` with its output weights set, c_u and c_du.
    """
    tracked = [t["outputs"][layout[0]::layout[1]] for t in training]
    spread = float(np.sqrt(np.mean(np.concatenate([y.ravel() for y in tracked]) ** 2)))
    c_z = c.output_weight_relative / spread ** 2 if spread > 0 else 0.0
    weighted = c.model_copy(update={"output_weight": c_z,
                                    "posterior_weight": c_z * c.posterior_weight / max(c.output_weight, 1e-300)})
    notes["output_spread"] = spread
    return weighted, c.input_weight_relative / u_max ** 2, c.rate_weight_relative / u_max ** 2


def _recorded_problem(store: ArtifactStore, job: Job, c: ControlConfig, rom: LinearROM, training: list[dict],
                      dt: float, notes: dict) -> ControlProblem:
    """The control problem of a recorded plan's controller (a recorded feasible reference): every
    output tracked with equal weight, the inputs bounded by ``control.u_max`` (default: the largest
    |u| of the training trials) and, on an input that the training trials never drove negative,
    from below by 0."""
    spec = job.config["reference"]
    if c.weights != "relative":
        raise EelromError("a recorded plan's controller takes relative weights (control.weights: relative); the "
                          "study's weights are on the eel's input scale")
    inputs = np.concatenate([t["inputs"] for t in training], axis=1)
    u_max = c.u_max or float(np.abs(inputs).max())
    if not u_max > 0:
        raise EelromError("the training trials' inputs are all zero: give control.u_max")
    pairs = np.array(c.input_pairs, int).reshape(-1, 2)
    if pairs.size and (pairs.min() < 0 or pairs.max() >= rom.m):
        raise EelromError(f"control.input_pairs {pairs.tolist()} names inputs beyond the recordings' {rom.m}")
    lower = np.where(inputs.min(axis=1) >= 0, 0.0, -np.inf)
    layout = (0, 1)  # every recorded output is a tracked coordinate
    reference = control_reference(spec, store, job, c.steps + c.horizon + 1, dt, None)
    weighted, c_u, c_du = relative_weights(c, training, layout, u_max, notes)
    return ControlProblem(rom, reference, control_weights(weighted, "feasible", rom.p, layout), layout,
                          pairs, lower, c_u, c_du, u_max, "feasible", c.steps, c, notes)


def training_fit(rom: LinearROM, training: list[dict]) -> float:
    """How well a ROM follows its own training trials: the largest closed-loop output error e_y
    over them, with the estimate stage's default observer (Luenberger, poles in [-0.5, 0.5]); inf
    when no such observer exists.

    Returns
    -------
    float
    """
    from ..estimation import closed_loop, luenberger_gain
    from ..estimation.evaluate import relative_error

    try:
        gain = luenberger_gain(rom)
    except NumericalFailure:
        return float("inf")
    return max(relative_error(t["outputs"], closed_loop(rom, t["inputs"], t["outputs"], gain)) for t in training)


def guard_start_factor(c: ControlConfig, fit: float) -> float:
    """``control.guard_start_factor``; ``auto``: 100 for a ROM whose :func:`training_fit` exceeds
    ``control.guard_trusted_fit``, else 1.

    Returns
    -------
    float

    Examples
    --------
    >>> c = ControlConfig(guard_start_factor="auto", guard_trusted_fit=0.05)
    >>> guard_start_factor(c, 0.02), guard_start_factor(c, 0.13), guard_start_factor(c.model_copy(update={"guard_start_factor": 10}), 0.13)
    (1.0, 100.0, 10.0)
    """
    if c.guard_start_factor != "auto":
        return float(c.guard_start_factor)
    return 100.0 if not fit <= c.guard_trusted_fit else 1.0


def select_control_run(plan, run: str | None = None, method: str | None = None, r: int | None = None,
                       trial: int | None = None) -> Job:
    """The one control run of ``plan`` that matches: a key prefix ``run``, or the controller's
    ``method`` and ``r`` and the feasible reference's ``trial`` (each optional).

    Returns
    -------
    Job

    Raises
    ------
    EelromError
        When no run or several match; the message lists them.
    """
    from .jobs import control_experiments, control_jobs

    if plan.simulate.recorded:  # controllers to serve, none to run
        runs = list({j.ref.key: j for _, exp in control_experiments(plan) for j in exp}.values())
    else:
        runs = control_jobs(plan)[2]
    hits = [j for j in runs
            if (run is None or j.ref.key.startswith(run))
            and (method is None or j.config["controller"]["method"] == method)
            and (r is None or j.config["controller"]["r"] == r)
            and (trial is None or j.config["reference"].get("trial") == trial)]
    if len(hits) == 1:
        return hits[0]

    def line(j: Job) -> str:
        c = j.config["controller"]
        return f"{j.ref.key} {c['method']} r={c['r']} trials={c['trials']} reference={j.config['reference']}"

    listing = "; ".join(line(j) for j in (hits or runs)[:8])
    raise EelromError(f"{'no' if not hits else len(hits)} control runs of plan '{plan.name}' match "
                      f"({'choose with --run KEY or --method/--r/--trial: ' if hits else 'the plan has: '}{listing})")


def check_verdict(store: ArtifactStore, job: Job) -> dict:
    """What a run's check (:func:`~eelrom.stages.jobs.check_job`) found: its ``check_e_r`` and whether
    the controller is ``held`` at zero input (the check's e_r at or above ``control.check_threshold``,
    or no e_r at all); empty for a run without a check.

    Returns
    -------
    dict
    """
    if "check" not in job.upstream:
        return {}
    e_r = float(store.open(job.upstream["check"]).attrs.get("e_r", float("nan")))
    return {"check_e_r": e_r, "held": not e_r < job.config["mpc"]["check_threshold"]}


def apply_check(controller, store: ArtifactStore, job: Job, log: Callable[[str], None] = lambda s: None) -> dict:
    """Hold ``controller`` at zero input when its check says so (:func:`check_verdict`).

    Returns
    -------
    dict
        The verdict.
    """
    verdict = check_verdict(store, job)
    controller.held = verdict.get("held", False)
    if controller.held:
        c = job.config["controller"]
        log(f"control {c}: held at zero input: its check on trial {c['trials'][0]} scored e_r "
            f"{verdict['check_e_r']:.3g}, not below control.check_threshold")
    return verdict


def deployed_controller(store: ArtifactStore, job: Job, log: Callable[[str], None] = lambda s: None):
    """The :class:`~eelrom.control.Controller` of a control run, as its closed loop runs it: its ROM,
    observer, MPC and reference, taking outputs as the robot measures them (the dataset's neutral
    output is subtracted), held at zero input if its check says so. A check not yet in the store is
    run first (on the nominal FEM robot; ``log`` hears of it).

    Returns
    -------
    Controller

    Raises
    ------
    EelromError
        When the ROM gives no controller (the message says why).
    """
    problem = control_problem(store, job)
    data = store.open(job.upstream["dataset"])
    controller = problem.backed_off_controller(neutral_output=data.load("neutral_output"))[0]
    if job.check is not None and not store.exists(job.check.ref):
        log(f"checking the controller on trial {job.check.config['reference']['trial']} (nominal robot) first")
        make_control_run(store, job.check, False, log)
    apply_check(controller, store, job, log)
    return controller


def measured_plant(store: ArtifactStore, job: Job) -> tuple[FullOrderPlant, float]:
    """The control run's FEM robot at rest as a plant that reports its outputs as measured
    (not centered), and its step ``dt`` (s). One step at zero input has run and been undone, so
    the kernels are compiled and the first factorization made before a real-time loop starts.

    Returns
    -------
    (FullOrderPlant, float)
    """
    from ..fem.robot_mesh import output_matrix
    from ..fem.trials import build_simulator

    data = store.open(job.upstream["dataset"])
    sim_cfg = dataset_sim_config(data)
    mesh = load_mesh(store.open(job.upstream["mesh"]))
    sim = build_simulator(mesh, sim_cfg.material.params(), sim_cfg.integrator.params())
    sim.step(np.zeros(mesh.n_inputs))
    sim.reset()
    c_out = output_matrix(mesh)
    return FullOrderPlant(sim, c_out, np.zeros(c_out.shape[0])), sim_cfg.integrator.dt


def make_control_run(store: ArtifactStore, job: Job, force: bool, log: Callable[[str], None]) -> None:
    """The control stage's runner: the job's controller, designed on its ROM, drives the FEM robot
    (perturbed as the job's plant says) along its reference; the loop's signals, the errors and the
    controller's settings go to the artifact. A ROM that gives no controller is recorded as such."""
    from ..control.loop import run_loop
    from ..control.rig import Rig
    from ..fem.robot_mesh import output_matrix
    from ..fem.trials import build_simulator

    cfg, spec = job.config, job.config["reference"]
    problem = control_problem(store, job)
    data = store.open(job.upstream["dataset"])
    sim_cfg = dataset_sim_config(data)
    mesh = load_mesh(store.open(job.upstream["mesh"]))
    steps, upstream = problem.steps, {k: r.key for k, r in job.upstream.items()}
    t0 = time.perf_counter()
    try:
        controller, backed = problem.backed_off_controller()
    except EelromError as exc:  # this ROM gives no controller: a recorded result of the sweep
        log(f"control {cfg['controller']}: no controller: {exc}")
        with store.writer(job.ref, config=cfg, upstream=upstream, force=force) as w:
            _write_no_controller(w, problem, cfg, steps, exc)
        return
    setup = time.perf_counter() - t0
    verdict = apply_check(controller, store, job, log)
    as_built = PlantConfig.model_validate(cfg.get("plant", {}))
    sim = build_simulator(mesh, sim_cfg.material.params(), sim_cfg.integrator.params(),
                          moduli_scale=as_built.region_scale(mesh.region_names), mass_scale=as_built.mass_scale)
    plant = Rig(FullOrderPlant(sim, output_matrix(mesh), data.load("neutral_output")), as_built.rig(),
                sim_cfg.integrator.dt, mesh.n_inputs)
    # the artifact is open (as a temporary) while the loop runs, so `eelrom status` shows how far it is
    with store.writer(job.ref, config=cfg, upstream=upstream, force=force) as w:
        def progress(k: int) -> None:
            if (k + 1) % 20 == 0:
                w.progress(k + 1, steps)
            if (k + 1) % 100 == 0:
                log(f"control step {k + 1}/{steps}")

        logd = run_loop(plant, controller, steps, progress=progress)
        if logd.diverged_at is not None:
            log(f"control {cfg['controller']} on {spec}: the robot diverged at step {logd.diverged_at}")
        ref = problem.reference[:, : steps + 1]
        w.write("outputs", logd.outputs, ("output", "time"))
        if not as_built.rig().ideal:
            w.write("measurements", logd.measurements, ("output", "time"))
        w.write("reference", ref, ("output", "time"))
        w.write("inputs", logd.inputs, ("input", "step"))
        w.write("estimates", logd.estimates, ("state", "time"))
        w.write("solve_seconds", logd.solve_seconds, ("step",))
        w.write("status", logd.status, ("step",))
        guard, qp = controller.guard, controller.mpc.qp
        w.attrs.update({**_run_errors(problem, spec, ref, logd, sim_cfg.integrator.dt),
                        "failures": int(controller.qp_failures),
                        "guard_backoffs": guard.events if guard else 0,
                        "guard_factor": guard.factor if guard else 1.0, "synthetic_reference": spec["kind"] == "physical",
                        "controller": cfg["controller"], "reference_spec": spec, "u_max": problem.u_max,
                        "weights": {"output": problem.weights.tolist(), "input": problem.input_weight,
                                    "rate": problem.rate_weight}, **backed, **verdict, **problem.notes,
                        "plant": cfg.get("plant", {"name": "nominal"}),
                        "meta": {"mpc_setup_seconds": setup, "loop_seconds": time.perf_counter() - t0,
                                 "qp_iterations": qp.iterations, "qp_restarts": qp.restarts,
                                 "qp_fallbacks": qp.fallbacks,
                                 "plant_solver": sim.solver.stats.as_dict(), "mkl_threads": sim.mkl_threads}})


def _run_errors(problem: ControlProblem, spec: dict, ref: np.ndarray, logd, dt: float) -> dict:
    """e_r, e_r and e_RMS per point of the loop ``logd`` on ``ref`` (p, K + 1): feasible runs over the
    whole run, bio and physical ones over their last 5 s, physical ones without the clamped head
    points; a diverged run scores NaN."""
    from ..control.metrics import last_seconds, pointwise_rms_error, pointwise_tracking_error, tracking_error

    scored = slice(None) if spec["kind"] == "feasible" else last_seconds(ref.shape[1], dt)
    lay = problem.layout
    points = list(range(2, problem.rom.p // lay[1])) if spec["kind"].startswith("physical") else None
    return {"e_r": tracking_error(ref, logd.outputs, points=points, window=scored, layout=lay),
            "e_r_point": pointwise_tracking_error(ref, logd.outputs, window=scored, layout=lay).tolist(),
            "e_rms_point": pointwise_rms_error(ref, logd.outputs, window=scored, layout=lay).tolist(),
            "diverged_at": logd.diverged_at, "divergence": logd.divergence}


def _write_no_controller(w, problem: ControlProblem, cfg: dict, steps: int, exc: Exception) -> None:
    """The run of a ROM that gives no controller: its reference and NaN errors, and why."""
    n_pts = problem.rom.p // problem.layout[1]
    w.write("reference", problem.reference[:, : steps + 1], ("output", "time"))
    w.attrs.update({"e_r": float("nan"), "e_r_point": [float("nan")] * n_pts,
                    "e_rms_point": [float("nan")] * n_pts, "failures": 0, "diverged_at": None,
                    "controller_error": str(exc), "synthetic_reference": cfg["reference"]["kind"] == "physical",
                    "controller": cfg["controller"], "reference_spec": cfg["reference"], "u_max": problem.u_max})
