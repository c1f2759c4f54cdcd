"""The dataset of Table I, the robot assembled from a mesh, and the A_H calibration.

Trial ``n`` (1..40) is row ``(n-1) // 5`` (amplitude pattern) and column
``(n-1) % 5`` (frequency) of Table I. Inputs are
``u_{2i}(t) = A_i sin(2 pi f t + phi_i)``, ``u_{2i+1} = -u_{2i}``, sampled at
``t_k = k dt`` for ``k = 0..steps``; ``u_k`` is held over step ``k -> k+1``.
"""

from __future__ import annotations

import math
from typing import Callable

import numpy as np

from ..config import MaterialConfig, SimulateConfig, TrialsConfig
from ..errors import EelromError, SimulationDiverged
from .fem import CorotationalModel
from .geometry import COUPLE, LAYER, SILICONE, EelMesh
from .simulator import Simulator

#: amplitude patterns (A_1, A_2, A_3) of Table I's rows: 'L' low, 'H' high, 0 off
AMPLITUDE_PATTERNS = (("L", 0, 0), (0, "L", 0), (0, 0, "L"), ("L", "L", "L"),
                      ("H", 0, 0), (0, "H", 0), (0, 0, "H"), ("H", "H", "H"))


def trial_parameters(trial: int, cfg: TrialsConfig) -> tuple[float, tuple]:
    """Frequency (Hz) and amplitude pattern of a trial number (1..40)."""
    if not 1 <= trial <= len(AMPLITUDE_PATTERNS) * len(cfg.frequencies):
        raise EelromError(f"trial {trial} is not in Table I (1..{len(AMPLITUDE_PATTERNS) * len(cfg.frequencies)})")
    row, col = divmod(trial - 1, len(cfg.frequencies))
    return cfg.frequencies[col], AMPLITUDE_PATTERNS[row]


def trial_inputs(trial: int, a_high: float, cfg: TrialsConfig, steps: int, dt: float) -> np.ndarray:
    """Chamber pressures (6, steps + 1) in kPa for one trial."""
    f, pattern = trial_parameters(trial, cfg)
    levels = {0: 0.0, "L": cfg.low_ratio * a_high, "H": a_high}
    t = np.arange(steps + 1) * dt
    u = np.zeros((6, steps + 1))
    for i, (level, phase) in enumerate(zip(pattern, cfg.phases_deg)):
        u[2 * i] = levels[level] * np.sin(2 * np.pi * f * t + math.radians(phase))
        u[2 * i + 1] = -u[2 * i]
    return u


def build_model(mesh: EelMesh, material: MaterialConfig, rotation: str = "polar",
                tangent: str = "projected") -> CorotationalModel:
    """The corotational model of the robot: moduli per region, lumped mass, pivots fixed."""
    young = np.empty(len(mesh.tets))
    young[mesh.region == SILICONE] = material.young_silicone
    young[mesh.region == LAYER] = material.young_layer
    young[mesh.region == COUPLE] = material.young_couple
    n = len(mesh.nodes)
    if material.total_mass is not None:
        mass = np.full(n, material.total_mass / n)
    else:
        from .geometry import tet_volumes

        vol = tet_volumes(mesh.nodes, mesh.tets)
        mass = np.bincount(mesh.tets.ravel(), weights=np.repeat(vol * material.density / 4, 4), minlength=n)
    return CorotationalModel(mesh.nodes, mesh.tets, young, material.poisson, mass, mesh.pivots, rotation, tangent)


def build_simulator(mesh: EelMesh, cfg: SimulateConfig) -> Simulator:
    model = build_model(mesh, cfg.material, cfg.integrator.rotation, cfg.integrator.tangent)
    return Simulator(model, mesh.tris, mesh.tri_chamber.astype(np.int64), cfg.integrator)


def _planar_angle(ref: np.ndarray, cur: np.ndarray) -> float:
    """Best-fit rotation angle (rad) in the x-z plane taking point set ``ref`` to ``cur`` (k, 3)."""
    a = ref[:, [0, 2]] - ref[:, [0, 2]].mean(0)
    b = cur[:, [0, 2]] - cur[:, [0, 2]].mean(0)
    return math.atan2(float(np.sum(a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0])), float(np.sum(a * b)))


def segment_bend_deg(x: np.ndarray, mesh: EelMesh, segment: int, geometry) -> float:
    """Bend of an actuated segment (deg): rotation of its posterior couple relative to its anterior end.

    The angle is counter-clockwise from +x toward +z; since the body runs toward -x,
    a positive bend turns the posterior end toward -z.
    """
    lo, hi = geometry.segments[segment]
    xn = x.reshape(-1, 3)
    rest = mesh.nodes
    front = (rest[:, 0] > hi - 10.0) & (rest[:, 0] <= hi)
    clo, chi = geometry.couples[segment]
    back = (rest[:, 0] >= clo) & (rest[:, 0] <= chi)
    if front.sum() < 3 or back.sum() < 3:
        raise EelromError(f"mesh too coarse to measure the bend of segment {segment}")
    return math.degrees(_planar_angle(rest[back], xn[back]) - _planar_angle(rest[front], xn[front]))


def calibrate_high_amplitude(sim: Simulator, mesh: EelMesh, geometry, target_deg: float,
                             segment: int = 0, step_deg: float = 2.0,
                             log: Callable[[str], None] = lambda s: None) -> dict:
    """Find A_H (kPa) whose static antagonistic load (+A_H, -A_H) bends ``segment`` by ``target_deg``.

    Continuation in pressure: static solves at increasing pressure, each from the
    previous equilibrium, in increments of about ``step_deg`` of bend, until the
    target is bracketed; then a last solve at the interpolated pressure. The bend
    is the magnitude of :func:`segment_bend_deg`. Raises if the structure fails
    (the suction chamber collapses) before the target is reached.
    """
    def u_of(p):
        u = np.zeros(6)
        u[2 * segment], u[2 * segment + 1] = p, -p
        return u

    def bend(x):
        return abs(segment_bend_deg(x, mesh, segment, geometry))

    x_small = sim.static_solve(u_of(1.0), tol=1e-6)
    gain = bend(x_small)  # deg per kPa at small load
    if not gain > 0:
        raise EelromError("calibration failed: a chamber pressure does not bend the segment")
    dp = step_deg / gain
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
            raise EelromError(
                f"calibration failed: segment {segment + 1} reaches at most {b_prev:.1f} deg (at {p_prev:.3g} kPa) "
                f"before the structure fails at {p:.3g} kPa; lower simulate.trials.target_bend_deg") from None
        b = bend(x)
        history.append((p, b))
        log(f"calibration: {p:.4g} kPa bends segment {segment + 1} by {b:.2f} deg")
        if b >= target_deg:
            break
        p_prev, b_prev, x_prev = p, b, x
    p_star = p_prev + (target_deg - b_prev) / (b - b_prev) * (p - p_prev)
    x = sim.static_solve(u_of(p_star), x0=x_prev, tol=1e-6)
    b_star = bend(x)
    history.append((p_star, b_star))
    log(f"calibration: A_H = {p_star:.4g} kPa bends segment {segment + 1} by {b_star:.2f} deg")
    return {"amplitude_high": float(p_star), "bend_deg": float(b_star), "target_deg": target_deg,
            "segment": segment + 1, "small_load_gain_deg_per_kPa": float(gain),
            "history": [[float(a), float(c)] for a, c in history]}
