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


@dataclass
class ControlProblem:
    """What a control run needs besides the plant: its ROM, reference, weights and input bound.

    Attributes
    ----------
    rom : the controller's LinearROM
    reference : (p, steps + horizon + 1) centered reference
    weights : (p,) output weights
    input_scale : factor on the study's input weights ((A_H of the study / A_H of the dataset)^2)
    u_max : input bound (kPa)
    """

    rom: object
    reference: np.ndarray
    weights: np.ndarray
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
                  rate_weight=mpc_cfg["rate_weight"] * self.input_scale, u_max=self.u_max)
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
    geometry = MeshConfig.model_validate(store.open(job.upstream["mesh"]).config).geometry
    reference = control_reference(spec, store, job, mpc_cfg["steps"] + mpc_cfg["horizon"] + 1, dt, geometry)
    # the study's weights are on inputs where A_H = 0.08
    scale = (mpc_cfg["study_input_scale"] / float(data.attrs["amplitude_high"])) ** 2
    return ControlProblem(rom, reference, control_weights(mpc_cfg, spec["kind"], rom.p), scale,
                          float(data.attrs["u_max"]))


def make_control_run(store: ArtifactStore, job: Job, force: bool, log: Callable[[str], None]) -> None:
    from ..control.loop import run_closed_loop
    from ..control.metrics import last_seconds, pointwise_rms_error, pointwise_tracking_error, tracking_error
    from ..robot.simulator import output_matrix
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
                               disturbance_gain=mpc_cfg["disturbance_gain"],
                               previous_input=mpc_cfg["previous_input"],
                               observer_timing=mpc_cfg["observer_timing"])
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
