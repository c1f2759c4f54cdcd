"""Runner of the control stage: the FEM robot in closed loop with an observer and a ROM-based MPC."""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Callable

import numpy as np

from ..config import MeshConfig, SimulateConfig
from ..errors import EelromError
from ..store import ArtifactStore
from .jobs import Job
from .models import load_rom
from .testbench import centered_trial, load_mesh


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
    from ..control import references as refs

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


def control_weights(cfg: dict, kind: str, p: int, layout: tuple[int, int] = (1, 2)) -> np.ndarray:
    """Diagonal output weights (p,): c_z on the tracked coordinate of every point (equal) or of the
    last 10 points (posterior); none on the other coordinates. ``layout`` is (position of the
    tracked coordinate within a point, coordinates per point): the eel's z of (x, z)."""
    coord, n = layout
    w = np.zeros(p)
    n_pts = p // n
    if cfg["weighting"] == "posterior":
        w[n * np.arange(max(n_pts - 10, 0), n_pts) + coord] = cfg["posterior_weight"]
    else:
        w[coord::n] = cfg["output_weight"]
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
    input_scale : factor on the study's input weights ((A_H of the study / A_H of the dataset)^2)
    u_max : input bound (kPa)
    """

    rom: object
    reference: np.ndarray
    weights: np.ndarray
    layout: tuple[int, int]
    input_pairs: np.ndarray
    input_lower: np.ndarray
    input_scale: float
    u_max: float

    def controller(self, mpc_cfg: dict):
        """The observer gain (r, p) and the MPC of ``mpc_cfg``; EelromError if this ROM gives none."""
        from ..control import MPC
        from ..estimation import luenberger_gain
        from ..estimation.observer import default_poles

        gain = luenberger_gain(self.rom, default_poles(self.rom.r, *mpc_cfg["poles"]))
        mpc = MPC(self.rom, horizon=mpc_cfg["horizon"], output_weights=self.weights,
                  input_weight=mpc_cfg["input_weight"] * self.input_scale,
                  rate_weight=mpc_cfg["rate_weight"] * self.input_scale, u_max=self.u_max,
                  input_pairs=self.input_pairs, u_min=self.input_lower)
        return gain, mpc


def dataset_sim_config(data) -> SimulateConfig:
    """The simulate settings a trial artifact was made with."""
    return SimulateConfig.model_validate({k: v for k, v in data.config.items() if k != "trial"})


def control_problem(store: ArtifactStore, job: Job) -> ControlProblem:
    """The :class:`ControlProblem` of a control job, from its upstream artifacts."""
    spec, mpc_cfg = job.config["reference"], job.config["mpc"]
    rom = load_rom(store.open(job.upstream["rom"]))
    data = store.open(job.upstream["dataset"])
    dt = dataset_sim_config(data).integrator.dt
    mesh_art = store.open(job.upstream["mesh"])
    mesh_cfg = MeshConfig.model_validate(mesh_art.config)
    if spec["kind"] != "feasible" and mesh_cfg.robot is not None:
        raise EelromError(f"{spec['kind']} references follow the parametric eel's centerline; a robot file's "
                          "robot tracks feasible references (control.reference: feasible)")
    mesh = load_mesh(mesh_art)
    layout = tracked_layout(mesh, mpc_cfg["tracked_axis"])
    reference = control_reference(spec, store, job, mpc_cfg["steps"] + mpc_cfg["horizon"] + 1, dt,
                                  mesh_cfg.geometry)
    # the study's weights are on inputs where A_H = 0.08
    scale = (mpc_cfg["study_input_scale"] / float(data.attrs["amplitude_high"])) ** 2
    return ControlProblem(rom, reference, control_weights(mpc_cfg, spec["kind"], rom.p, layout), layout,
                          mesh.input_pairs, mesh.input_lower, scale, float(data.attrs["u_max"]))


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
    from .jobs import control_jobs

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


def deployed_controller(store: ArtifactStore, job: Job):
    """The :class:`~eelrom.control.Controller` of a control run, as its closed loop runs it: its ROM,
    observer, MPC and reference, taking outputs as the robot measures them (the dataset's rest
    outputs are subtracted).

    Returns
    -------
    Controller

    Raises
    ------
    EelromError
        When the ROM gives no controller (the message says why).
    """
    from ..control import Controller

    mpc_cfg = job.config["mpc"]
    problem = control_problem(store, job)
    gain, mpc = problem.controller(mpc_cfg)
    data = store.open(job.upstream["dataset"])
    return Controller(mpc, gain, problem.reference, output_offset=data.load("neutral_output"),
                      disturbance_gain=mpc_cfg["disturbance_gain"], previous_input=mpc_cfg["previous_input"],
                      observer_timing=mpc_cfg["observer_timing"])


def measured_plant(store: ArtifactStore, job: Job) -> tuple[FullOrderPlant, float]:
    """The control run's FEM robot at rest as a plant that reports its outputs as measured
    (not centered), and its step ``dt`` (s). One step at zero input has run and been undone, so
    the kernels are compiled and the first factorization made before a real-time loop starts.

    Returns
    -------
    (FullOrderPlant, float)
    """
    from ..robot.robot_mesh import output_matrix
    from ..robot.trials import build_simulator

    data = store.open(job.upstream["dataset"])
    sim_cfg = dataset_sim_config(data)
    mesh = load_mesh(store.open(job.upstream["mesh"]))
    sim = build_simulator(mesh, sim_cfg.material.params(), sim_cfg.integrator.params())
    sim.step(np.zeros(mesh.n_inputs))
    sim.reset()
    c_out = output_matrix(mesh)
    return FullOrderPlant(sim, c_out, np.zeros(c_out.shape[0])), sim_cfg.integrator.dt


def make_control_run(store: ArtifactStore, job: Job, force: bool, log: Callable[[str], None]) -> None:
    from ..control.loop import run_closed_loop
    from ..control.metrics import last_seconds, pointwise_rms_error, pointwise_tracking_error, tracking_error
    from ..robot.robot_mesh import output_matrix
    from ..robot.trials import build_simulator

    cfg, spec, mpc_cfg = job.config, job.config["reference"], job.config["mpc"]
    problem = control_problem(store, job)
    rom, reference, u_max, scale = problem.rom, problem.reference, problem.u_max, problem.input_scale
    data = store.open(job.upstream["dataset"])
    sim_cfg = dataset_sim_config(data)
    mesh = load_mesh(store.open(job.upstream["mesh"]))
    y_neutral = data.load("neutral_output")
    steps, dt = mpc_cfg["steps"], sim_cfg.integrator.dt
    t0 = time.perf_counter()
    try:
        gain, mpc = problem.controller(mpc_cfg)
    except EelromError as exc:  # this ROM gives no controller: a recorded result of the sweep
        log(f"control {cfg['controller']}: no controller: {exc}")
        with store.writer(job.ref, config=cfg, upstream={k: r.key for k, r in job.upstream.items()},
                          force=force) as w:
            w.write("reference", reference[:, : steps + 1], ("output", "time"))
            n_pts = rom.p // problem.layout[1]
            w.attrs.update({"e_r": float("nan"), "e_r_point": [float("nan")] * n_pts,
                            "e_rms_point": [float("nan")] * n_pts, "failures": 0, "diverged_at": None,
                            "controller_error": str(exc), "synthetic_reference": spec["kind"] == "physical",
                            "controller": cfg["controller"], "reference_spec": spec, "u_max": u_max})
        return
    setup = time.perf_counter() - t0
    sim = build_simulator(mesh, sim_cfg.material.params(), sim_cfg.integrator.params())
    plant = FullOrderPlant(sim, output_matrix(mesh), y_neutral)
    # the artifact is open (as a temporary) while the loop runs, so `eelrom status` shows how far it is
    with store.writer(job.ref, config=cfg, upstream={k: r.key for k, r in job.upstream.items()}, force=force) as w:
        def progress(k: int) -> None:
            if (k + 1) % 20 == 0:
                w.progress(k + 1, steps)
            if (k + 1) % 100 == 0:
                log(f"control step {k + 1}/{steps}")

        logd = run_closed_loop(plant, mpc, gain, reference, steps, progress=progress,
                               disturbance_gain=mpc_cfg["disturbance_gain"],
                               previous_input=mpc_cfg["previous_input"],
                               observer_timing=mpc_cfg["observer_timing"])
        if logd.diverged_at is not None:
            log(f"control {cfg['controller']} on {spec}: the robot diverged at step {logd.diverged_at}")
        ref = reference[:, : steps + 1]
        scored = slice(None) if spec["kind"] == "feasible" else last_seconds(steps + 1, dt)
        lay = problem.layout
        points = list(range(2, rom.p // lay[1])) if spec["kind"].startswith("physical") else None
        # a diverged run scores NaN (the report shows where it diverged)
        metrics = {"e_r": tracking_error(ref, logd.outputs, points=points, window=scored, layout=lay),
                   "e_r_point": pointwise_tracking_error(ref, logd.outputs, window=scored, layout=lay).tolist(),
                   "e_rms_point": pointwise_rms_error(ref, logd.outputs, window=scored, layout=lay).tolist(),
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
                                 "qp_iterations": mpc.qp.iterations, "qp_restarts": mpc.qp.restarts,
                                 "qp_fallbacks": mpc.qp.fallbacks,
                                 "plant_solver": sim.solver.stats.as_dict(), "mkl_threads": sim.mkl_threads}})
