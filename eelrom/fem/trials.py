"""The dataset's inputs, the robot assembled from a mesh, and the A_H calibration.

Table I: trial ``n`` (1..40) is row ``(n-1) // 5`` (amplitude pattern) and column
``(n-1) % 5`` (frequency). Inputs are ``u_{2i}(t) = A_i sin(2 pi f t + phi_i)``,
``u_{2i+1} = -u_{2i}``. A schedule gives each trial's frequency and per-input amplitudes
and phases instead. Inputs are sampled at ``t_k = k dt`` for ``k = 0..steps``; ``u_k`` is
held over step ``k -> k+1``.
"""

from __future__ import annotations

import math
from typing import Callable

import numpy as np

from ..errors import InvalidArgument, NumericalFailure, SimulationDiverged
from .model import CorotationalModel
from .params import CalibrationTarget, Dataset, Integrator, Material
from .robot_mesh import RobotMesh, node_masses, tet_volumes
from .simulator import Simulator

#: amplitude patterns (A_1, A_2, A_3) of Table I's rows: 'L' low, 'H' high, 0 off
AMPLITUDE_PATTERNS = (("L", 0, 0), (0, "L", 0), (0, 0, "L"), ("L", "L", "L"),
                      ("H", 0, 0), (0, "H", 0), (0, 0, "H"), ("H", "H", "H"))


def trial_parameters(trial: int, cfg: Dataset) -> tuple[float, tuple]:
    """Frequency (Hz) and amplitudes of a trial: Table I's pattern (such as ``("L", 0, 0)``), or the
    schedule entry's amplitudes in units of A_H.

    Returns
    -------
    frequency : float
    amplitudes : tuple
    """
    if cfg.schedule:
        if not 1 <= trial <= len(cfg.schedule):
            raise InvalidArgument(f"trial {trial} is not in the schedule (1..{len(cfg.schedule)})")
        entry = cfg.schedule[trial - 1]
        return (entry.frequency, tuple(entry.amplitude)) if entry.csv is None else (float("nan"), ())
    if not 1 <= trial <= len(AMPLITUDE_PATTERNS) * len(cfg.frequencies):
        raise InvalidArgument(f"trial {trial} is not in Table I (1..{len(AMPLITUDE_PATTERNS) * len(cfg.frequencies)})")
    row, col = divmod(trial - 1, len(cfg.frequencies))
    return cfg.frequencies[col], AMPLITUDE_PATTERNS[row]


def trial_inputs(trial: int, a_high: float, cfg: Dataset, steps: int, dt: float,
                 n_inputs: int = 6) -> np.ndarray:
    """Inputs (m, steps + 1) in kPa for one trial.

    Table I drives three antagonistic pairs (``m = 6``); a schedule entry gives one amplitude
    (and phase) per input and must have ``n_inputs`` of them.

    Returns
    -------
    (m, steps + 1) ndarray
    """
    f, pattern = trial_parameters(trial, cfg)
    t = np.arange(steps + 1) * dt
    if cfg.schedule:
        entry = cfg.schedule[trial - 1]
        if entry.csv is not None:
            return csv_inputs(entry.csv, t, n_inputs, trial)
        if len(entry.amplitude) != n_inputs:
            raise InvalidArgument(f"schedule trial {trial} gives {len(entry.amplitude)} amplitudes but the robot has "
                              f"{n_inputs} inputs")
        phases = np.radians(entry.phase_deg or [0.0] * n_inputs)
        offset = np.asarray(entry.offset or [0.0] * n_inputs)[:, None]
        wave = np.asarray(entry.amplitude)[:, None] * np.sin(2 * np.pi * f * t[None, :] + phases[:, None])
        return a_high * (offset + wave)
    if n_inputs != 6:
        raise InvalidArgument(f"Table I drives six chambers in three pairs; this robot has {n_inputs} inputs: "
                          "give simulate.trials.schedule")
    levels = {0: 0.0, "L": cfg.low_ratio * a_high, "H": a_high}
    u = np.zeros((6, steps + 1))
    for i, (level, phase) in enumerate(zip(pattern, cfg.phases_deg)):
        u[2 * i] = levels[level] * np.sin(2 * np.pi * f * t + math.radians(phase))
        u[2 * i + 1] = -u[2 * i]
    return u


def csv_inputs(path: str, t: np.ndarray, n_inputs: int, trial: int) -> np.ndarray:
    """Inputs (m, K) at times ``t`` from a CSV of ``time, u_0, ..., u_{m-1}`` (s, kPa; a header row),
    linear between its samples.

    Returns
    -------
    (m, K) ndarray
    """
    from pathlib import Path

    try:
        data = np.loadtxt(Path(path), delimiter=",", skiprows=1, ndmin=2)
    except (OSError, ValueError) as exc:
        raise InvalidArgument(f"schedule trial {trial}: {path} is not a CSV of time and {n_inputs} inputs: {exc}") from None
    if data.shape[1] != n_inputs + 1:
        raise InvalidArgument(f"schedule trial {trial}: {path} has {data.shape[1] - 1} input columns, the robot "
                          f"{n_inputs} inputs")
    if not (np.diff(data[:, 0]) > 0).all():
        raise InvalidArgument(f"schedule trial {trial}: the times in {path} must increase")
    if data[0, 0] > t[0] + 1e-9 or data[-1, 0] < t[-1] - 1e-9:
        raise InvalidArgument(f"schedule trial {trial}: {path} covers {data[0, 0]:g}..{data[-1, 0]:g} s but the trial "
                          f"runs {t[0]:g}..{t[-1]:g} s; shorten simulate.steps or extend the file")
    return np.stack([np.interp(t, data[:, 0], data[:, 1 + j]) for j in range(n_inputs)])


def build_model(mesh: RobotMesh, material: Material, rotation: str = "polar", tangent: str = "projected",
                moduli_scale=None, mass_scale: float = 1.0) -> CorotationalModel:
    """The corotational model of the robot: moduli per region, lumped mass, fixed set held.

    A mesh that carries its materials (a robot file) uses them; otherwise (the parametric
    eel) ``material`` gives the silicone, layer and couple moduli and the mass.
    ``moduli_scale`` (one factor per region of ``mesh.region_names``; None: 1) and ``mass_scale``
    make the robot as built differ from the one the ROMs were fitted to.

    Returns
    -------
    CorotationalModel
    """
    scale = np.ones(len(mesh.region_names)) if moduli_scale is None else np.asarray(moduli_scale, float)
    if scale.shape != (len(mesh.region_names),):
        raise InvalidArgument(f"moduli_scale needs one factor per region ({len(mesh.region_names)}), got {scale.shape}")
    if len(mesh.materials):
        props = mesh.materials[mesh.region]
        return CorotationalModel(mesh.nodes, mesh.tets, props[:, 0] * scale[mesh.region], props[:, 1],
                                 mass_scale * node_masses(mesh), mesh.fixed_nodes, rotation, tangent)
    moduli = {"silicone": material.young_silicone, "layer": material.young_layer, "couple": material.young_couple}
    young = np.array([moduli[name] for name in mesh.region_names])[mesh.region] * scale[mesh.region]
    n = len(mesh.nodes)
    if material.total_mass is not None:
        mass = np.full(n, material.total_mass / n)
    else:
        vol = tet_volumes(mesh.nodes, mesh.tets)
        mass = np.bincount(mesh.tets.ravel(), weights=np.repeat(vol * material.density / 4, 4), minlength=n)
    return CorotationalModel(mesh.nodes, mesh.tets, young, material.poisson, mass_scale * mass, mesh.fixed_nodes,
                             rotation, tangent)


def build_simulator(mesh: RobotMesh, material: Material = Material(), integrator: Integrator = Integrator(),
                    moduli_scale=None, mass_scale: float = 1.0) -> Simulator:
    """The robot's simulator at rest: its model (:func:`build_model`) stepped by ``integrator``.

    Returns
    -------
    Simulator
    """
    model = build_model(mesh, material, integrator.rotation, integrator.tangent, moduli_scale, mass_scale)
    return Simulator(model, mesh.tris, mesh.tri_chamber.astype(np.int64), integrator,
                     chamber_inputs=mesh.chamber_inputs)


def _planar_angle(ref: np.ndarray, cur: np.ndarray, plane: tuple[int, int] = (0, 2)) -> float:
    """Best-fit rotation angle (rad) in the ``plane`` (default x-z) taking point set ``ref`` to ``cur`` (k, 3)."""
    a = ref[:, list(plane)] - ref[:, list(plane)].mean(0)
    b = cur[:, list(plane)] - cur[:, list(plane)].mean(0)
    return math.atan2(float(np.sum(a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0])), float(np.sum(a * b)))


def segment_bend_deg(x: np.ndarray, mesh: RobotMesh, segment: int, geometry) -> float:
    """Bend of an actuated segment (deg): rotation of its posterior couple relative to its anterior end.

    The angle is counter-clockwise from +x toward +z; since the body runs toward -x,
    a positive bend turns the posterior end toward -z.

    Returns
    -------
    float
    """
    lo, hi = geometry.segments[segment]
    xn = x.reshape(-1, 3)
    rest = mesh.nodes
    front = (rest[:, 0] > hi - 10.0) & (rest[:, 0] <= hi)
    clo, chi = geometry.couples[segment]
    back = (rest[:, 0] >= clo) & (rest[:, 0] <= chi)
    if front.sum() < 3 or back.sum() < 3:
        raise InvalidArgument(f"mesh too coarse to measure the bend of segment {segment}")
    return math.degrees(_planar_angle(rest[back], xn[back]) - _planar_angle(rest[front], xn[front]))


def calibrate_high_amplitude(sim: Simulator, mesh: RobotMesh, geometry, target_deg: float,
                             segment: int = 0, step_deg: float = 2.0,
                             log: Callable[[str], None] = lambda s: None) -> dict:
    """Find A_H (kPa) whose static antagonistic load (+A_H, -A_H) bends the eel's ``segment`` by
    ``target_deg`` (the magnitude of :func:`segment_bend_deg`); see :func:`calibrate_amplitude`.

    Returns
    -------
    dict
        As :func:`calibrate_amplitude`'s.
    """
    def u_of(p):
        u = np.zeros(mesh.n_inputs)
        u[2 * segment], u[2 * segment + 1] = p, -p
        return u

    result = calibrate_amplitude(sim, u_of, lambda x: abs(segment_bend_deg(x, mesh, segment, geometry)),
                                 target_deg, step_deg, f"the bend of segment {segment + 1}", "deg", log)
    return {**result, "bend_deg": result["achieved"], "target_deg": target_deg, "segment": segment + 1}


def calibrate_amplitude(sim: Simulator, u_of: Callable[[float], np.ndarray], measure: Callable[[np.ndarray], float],
                        target: float, step: float, what: str, unit: str,
                        log: Callable[[str], None] = lambda s: None) -> dict:
    """The pressure ``p`` (kPa) whose static load ``u_of(p)`` makes ``measure(x) = target``.

    Continuation in pressure: static solves at increasing pressure, each from the
    previous equilibrium, in increments of about ``step`` (in the measure's unit), until the
    target is bracketed; then a last solve at the interpolated pressure. Raises if the
    structure fails (a chamber collapses) before the target is reached.

    Returns
    -------
    dict
        ``amplitude_high`` (kPa), ``achieved``, ``small_load_gain`` (per kPa) and the
        continuation ``history`` as ``[pressure, measure]`` pairs.
    """
    x_small = sim.static_solve(u_of(1.0), tol=1e-6)
    gain = measure(x_small)  # per kPa at small load
    if not gain > 0:
        raise NumericalFailure(f"calibration failed: a pressure on the calibration input does not change {what}")
    dp = step / gain
    history = [(1.0, gain)]
    p_prev, b_prev, x_prev = 0.0, 0.0, sim.model.nodes.ravel().copy()
    halvings = 0
    while True:
        p = p_prev + dp
        try:
            x = sim.static_solve(u_of(p), x0=x_prev, tol=1e-6)
        except SimulationDiverged:
            if halvings < 4:  # a smaller continuation step
                dp, halvings = dp / 2, halvings + 1
                continue
            raise NumericalFailure(
                f"calibration failed: {what} reaches at most {b_prev:.3g} {unit} (at {p_prev:.3g} kPa) "
                f"before the structure fails at {p:.3g} kPa; lower the calibration target") from None
        b = measure(x)
        history.append((p, b))
        log(f"calibration: {p:.4g} kPa gives {what} = {b:.3g} {unit}")
        if b >= target:
            break
        p_prev, b_prev, x_prev = p, b, x
    p_star = p_prev + (target - b_prev) / (b - b_prev) * (p - p_prev)
    x = sim.static_solve(u_of(p_star), x0=x_prev, tol=1e-6)
    b_star = measure(x)
    history.append((p_star, b_star))
    log(f"calibration: A_H = {p_star:.4g} kPa gives {what} = {b_star:.3g} {unit}")
    return {"amplitude_high": float(p_star), "achieved": float(b_star), "small_load_gain": float(gain),
            "history": [[float(a), float(c)] for a, c in history]}


def robot_calibration(sim: Simulator, mesh: RobotMesh, cal: CalibrationTarget, units_mm: float, size_mm: float,
                      log: Callable[[str], None] = lambda s: None) -> dict:
    """A_H that meets the target ``cal`` on its input, the antagonistic partner of that input (if any)
    at minus the pressure; file units are ``units_mm`` mm, the mesh size ``size_mm`` mm.

    Returns
    -------
    dict
        As :func:`calibrate_amplitude`'s, with ``input``.
    """
    partner = {int(a): int(b) for a, b in mesh.input_pairs} | {int(b): int(a) for a, b in mesh.input_pairs}

    def u_of(p):
        u = np.zeros(mesh.n_inputs)
        u[cal.input] = p
        if cal.input in partner:
            u[partner[cal.input]] = -p
        return u

    radius = (cal.radius * units_mm) if cal.radius else 2 * size_mm
    rest = mesh.nodes

    def near(point):
        d = np.linalg.norm(rest - np.asarray(point) * units_mm, axis=1)
        sel = np.flatnonzero(d <= radius)
        if len(sel) < 3:
            raise InvalidArgument(f"calibration: fewer than 3 nodes lie within {radius:.3g} mm of {list(point)}; "
                              "set calibration.radius")
        return sel

    if cal.bend_deg is not None:
        a, b = near(cal.between[0]), near(cal.between[1])
        plane = list(cal.plane)

        def measure(x):
            xn = x.reshape(-1, 3)
            return abs(math.degrees(_planar_angle(rest[b], xn[b], plane) - _planar_angle(rest[a], xn[a], plane)))

        result = calibrate_amplitude(sim, u_of, measure, cal.bend_deg, max(cal.bend_deg / 8, 0.5),
                                     f"the bend between {list(cal.between[0])} and {list(cal.between[1])}", "deg", log)
    else:
        sel, k = near(cal.point), cal.axis

        def measure(x):
            return abs(float((x.reshape(-1, 3)[sel, k] - rest[sel, k]).mean())) / units_mm

        result = calibrate_amplitude(sim, u_of, measure, cal.displacement, cal.displacement / 8,
                                     f"the {'xyz'[cal.axis]}-displacement at {list(cal.point)}", "file units", log)
    return {**result, "input": cal.input}
