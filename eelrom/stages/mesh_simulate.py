"""Runners of the testbench stages: the mesh, the calibration of A_H, and the trials of Table I."""

from __future__ import annotations

import time
from typing import Callable

import numpy as np

from ..config import MeshConfig, SimulateConfig
from ..errors import EelromError, SimulationDiverged
from ..store import Artifact, ArtifactRef, ArtifactStore
from .jobs import Job


def make_mesh(store: ArtifactStore, job: Job, force: bool, log: Callable[[str], None]) -> None:
    """The mesh stage's runner: the parametric eel of the job's mesh section, or the robot its robot file
    describes, meshed and written with its summary."""
    cfg = MeshConfig.model_validate(job.config)
    t0 = time.perf_counter()
    if cfg.robot is not None:
        from ..mesh.from_file import build_robot

        mesh = build_robot(cfg.robot)
    else:
        from ..mesh.geometry import build_mesh

        mesh = build_mesh(cfg.geometry.params(), cfg.params())
    with store.writer(job.ref, config=job.config, force=force) as w:
        write_mesh(w, mesh)
        w.attrs["summary"] = mesh_summary(mesh)
        w.attrs["meta"] = {"mesh_seconds": time.perf_counter() - t0}


def write_mesh(w, mesh) -> None:
    from ..fem.robot_mesh import ARRAYS

    for name in ARRAYS:
        w.write(name, np.asarray(getattr(mesh, name)), _DIMS[name])
    w.attrs["region_names"] = list(mesh.region_names)
    w.attrs["chamber_names"] = list(mesh.chamber_names)


_DIMS = {"nodes": ("node", "xyz"), "tets": ("tet", "vertex"), "region": ("tet",), "tris": ("tri", "corner"),
         "tri_chamber": ("tri",), "fixed_nodes": ("fixed",), "output_points": ("point", "xyz"),
         "output_nodes": ("point", "neighbor"), "output_axes": ("axis",), "chamber_inputs": ("chamber", "input"),
         "input_pairs": ("pair", "side"), "input_lower": ("input",), "materials": ("region", "property"), "quality": ("tet",)}


def mesh_summary(mesh) -> dict:
    q = mesh.quality
    return {"nodes": len(mesh.nodes), "dof": mesh.n_dof, "tets": len(mesh.tets),
            "chamber_triangles": len(mesh.tris), "chambers": mesh.n_chambers, "inputs": mesh.n_inputs,
            "outputs": mesh.n_outputs, "fixed_nodes": len(mesh.fixed_nodes),
            "tets_per_region": {name: int((mesh.region == i).sum()) for i, name in enumerate(mesh.region_names)},
            "quality_min": float(q.min()) if len(q) else None,
            "quality_mean": float(q.mean()) if len(q) else None,
            "quality_below_0.1": int((q < 0.1).sum()) if len(q) else None,
            "cavity_fit": getattr(mesh, "cavity_fit", {})}


def load_mesh(art: Artifact):
    from ..fem.robot_mesh import ARRAYS, RobotMesh

    return RobotMesh(**{k: art.load(k) for k in ARRAYS}, region_names=tuple(art.attrs["region_names"]),
                     chamber_names=tuple(art.attrs["chamber_names"]))


def make_calibration(store: ArtifactStore, job: Job, force: bool, log: Callable[[str], None]) -> None:
    """The calibration runner: A_H (the high amplitude) that meets the study's bend of the eel's first
    segment, or a robot file's calibration target, at static equilibrium on the job's mesh."""
    from ..fem.trials import build_simulator, calibrate_high_amplitude, robot_calibration
    from ..mesh.robot_file import Calibration

    mesh_art = store.open(job.upstream["mesh"])
    mesh = load_mesh(mesh_art)
    cfg = job.config
    material = SimulateConfig(material=cfg.get("material", {})).material.params()
    sim = build_simulator(mesh, material)
    try:
        if "robot_calibration" in cfg:
            result = robot_calibration(sim, mesh, Calibration.model_validate(cfg["robot_calibration"]).params(),
                                       cfg["unit_mm"], cfg["size_mm"], log=log)
        else:
            geometry = MeshConfig.model_validate(mesh_art.config).geometry.params()
            result = calibrate_high_amplitude(sim, mesh, geometry, cfg["target_bend_deg"], log=log)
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


def make_recorded_trial(store: ArtifactStore, job: Job, force: bool, log: Callable[[str], None]) -> None:
    """A trial recorded elsewhere, read and checked (:mod:`eelrom.recordings`); centered on its first sample."""
    from ..recordings import read_recording

    e, trial = job.config["recorded"], job.config["trial"]
    d = read_recording(e["file"], job.config["dt"], time=e["time"], inputs=e["inputs"], outputs=e["outputs"],
                       nonuniform=e["nonuniform"])
    with store.writer(job.ref, config=job.config, upstream={}, force=force) as w:
        if d["states"] is not None:
            w.write("states", d["states"], ("dof", "time"), chunks=(d["states"].shape[0], 50))
            w.write("neutral_state", d["states"][:, 0], ("dof",))
        w.write("inputs", d["inputs"], ("input", "time"))
        w.write("outputs", d["outputs"], ("output", "time"))
        w.write("time", d["time"], ("time",))
        w.write("neutral_output", d["outputs"][:, 0], ("output",))
        w.attrs.update({"trial": trial, "recorded_from": e["file"], "frequency": float("nan"), "pattern": [],
                        "amplitude_high": float("nan"), "u_max": float(np.abs(d["inputs"]).max()),
                        "meta": {"samples": len(d["time"]), "states": d["states"] is not None}})
    log(f"trial {trial}: imported {len(d['time'])} samples from {e['file']}")


def make_trial(store: ArtifactStore, job: Job, force: bool, log: Callable[[str], None]) -> None:
    """The simulate stage's runner: trial ``job.config["trial"]`` of the FEM robot of the job's mesh,
    its states streamed to the artifact in chunks, or a recorded trial imported."""
    if "recorded" in job.config:
        return make_recorded_trial(store, job, force, log)
    from ..fem.trials import build_simulator, trial_inputs, trial_parameters

    cfg = SimulateConfig.model_validate({k: v for k, v in job.config.items() if k != "trial"})
    trial = job.config["trial"]
    mesh = load_mesh(store.open(job.upstream["mesh"]))
    a_high, source = amplitude_high(store, job.config, job.upstream)
    u_max = cfg.trials.umax_ratio * a_high
    if u_max > cfg.trials.pressure_limit:
        raise EelromError(f"u_max = {u_max:.4g} kPa (from A_H = {a_high:.4g} kPa) exceeds "
                          f"trials.pressure_limit = {cfg.trials.pressure_limit:g} kPa")
    u = trial_inputs(trial, a_high, cfg.trials.params(), cfg.steps, cfg.integrator.dt, mesh.n_inputs)
    _check_trial_inputs(u, mesh, trial, a_high)
    sim = build_simulator(mesh, cfg.material.params(), cfg.integrator.params())
    x_neutral = sim.state.x.copy()
    t0 = time.perf_counter()
    with store.writer(job.ref, config=job.config,
                      upstream={k: r.key for k, r in job.upstream.items()}, force=force) as w:
        outputs, step_seconds = _simulate_into(w, sim, mesh, u, cfg.steps, f"trial {trial}", a_high)
        f, pattern = trial_parameters(trial, cfg.trials.params())
        w.write("inputs", u, ("input", "time"))
        w.write("outputs", outputs, ("output", "time"))
        w.write("time", np.arange(cfg.steps + 1) * cfg.integrator.dt, ("time",))
        w.write("neutral_state", x_neutral, ("dof",))
        w.write("neutral_output", outputs[:, 0], ("output",))
        w.write("step_seconds", step_seconds, ("step",))
        w.attrs.update({
            "trial": trial, "frequency": f, "pattern": [str(p) for p in pattern],
            "amplitude_high": a_high, "amplitude_high_source": source, "u_max": u_max,
            "solver": sim.solver.stats.as_dict(),
            "meta": {"simulate_seconds": time.perf_counter() - t0, "n_dof": sim.model.n_dof,
                     "mkl_threads": sim.mkl_threads},
        })


def _check_trial_inputs(u: np.ndarray, mesh, trial: int, a_high: float) -> None:
    """Refuse inputs (m, K) below an input's min_pressure or unequal on an antagonistic pair."""
    low = np.flatnonzero(u.min(axis=1) < mesh.input_lower - 1e-9 * max(a_high, 1e-30))
    if len(low):
        i = int(low[0])
        raise EelromError(f"trial {trial} takes input {i} to {u[i].min():.4g} kPa, below its min_pressure "
                          f"{mesh.input_lower[i]:g} kPa; give the schedule an offset")
    for a, b in mesh.input_pairs:
        if not np.allclose(u[b], -u[a]):
            raise EelromError(f"trial {trial} drives inputs {a} and {b}, an antagonistic pair, with u_{b} != -u_{a}; "
                              f"give input {b} minus input {a}'s amplitude and the same phase")


def _simulate_into(w, sim, mesh, u: np.ndarray, steps: int, what: str, a_high: float, chunk: int = 50):
    """Step ``sim`` ``steps`` = K times under the inputs ``u`` (m, >= K) from its current state, writing
    the states (n, K + 1) to the writer ``w`` in chunks of ``chunk`` steps.

    Returns
    -------
    outputs : (p, K + 1) the output points' coordinates
    step_seconds : (K,) each step's time
    """
    from ..fem.robot_mesh import output_matrix

    c_out, n = output_matrix(mesh), sim.model.n_dof
    states = w.create("states", (n, steps + 1), np.float64, ("dof", "time"), chunks=(n, chunk))
    outputs, buf, step_seconds = np.empty((c_out.shape[0], steps + 1)), np.empty((n, chunk)), np.empty(steps)
    buf[:, 0] = sim.state.x
    outputs[:, 0] = c_out @ sim.state.x
    for k in range(steps):
        ts = time.perf_counter()
        try:
            s = sim.step(u[:, k])
        except SimulationDiverged as exc:
            raise SimulationDiverged(
                f"{what} diverged at {exc}; lower simulate.integrator.dt, refine the mesh "
                f"or lower the amplitude (A_H = {a_high:.4g} kPa)") from None
        step_seconds[k] = time.perf_counter() - ts
        j = (k + 1) % chunk
        buf[:, j] = s.x
        outputs[:, k + 1] = c_out @ s.x
        if j == chunk - 1 or k + 1 == steps:
            start = (k + 1) - j
            states[:, start:k + 2] = buf[:, : j + 1]
            w.progress(k + 1, steps)
    return outputs, step_seconds


def centered_trial(art: Artifact, states: bool = True) -> dict[str, np.ndarray]:
    """A trial's data about the neutral configuration: states (n, K), inputs (m, K), outputs (p, K)."""
    out = {"inputs": art.load("inputs"),
           "outputs": art.load("outputs") - art.load("neutral_output")[:, None]}
    if states:
        out["states"] = art.load("states") - art.load("neutral_state")[:, None]
    return out
