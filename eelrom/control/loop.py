"""The closed loop: plant -> observer -> MPC -> plant, one step per sample.

At step k the observer's estimate ``x^_k`` (predictor form, built from outputs up
to k-1) seeds the MPC with the reference ``y*_{k+1..k+T}`` and the previous input;
the first planned input ``u_k`` drives the plant; then the observer takes ``y_k``:
``x^_{k+1} = A x^_k + B u_k + L (y_k - C x^_k - D u_k)``. Outputs are centered.

Optionally (``disturbance_gain`` g > 0, offset-free MPC) a constant output
disturbance ``d`` is estimated from the observer's residual,
``d^_{k+1} = d^_k + g (y_k - d^_k - C x^_k - D u_k)``; the observer then works on
``y_k - d^_k`` and the MPC tracks ``y* - d^_k``. A ROM whose steady-state gain
is wrong otherwise settles the plant into a constant offset (or winds its inputs
up to the bound trying to remove one); the estimate of d gives the loop integral action.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Callable, Protocol

import numpy as np

from ..errors import InvalidArgument, SimulationDiverged
from .mpc import MPC


class Plant(Protocol):
    def output(self) -> np.ndarray: ...  # centered outputs (p,)
    def step(self, u: np.ndarray) -> None: ...


@dataclass
class LoopLog:
    """Everything a closed-loop run records.

    Attributes
    ----------
    outputs : (p, K + 1) centered plant outputs y_0 .. y_K
    inputs : (m, K) applied inputs u_0 .. u_{K-1}
    estimates : (r, K + 1) observer states
    solve_seconds : (K,)
    status : (K,) 1 solved, 0 failed (shifted previous plan applied)
    diverged_at : step at which the plant diverged (arrays are NaN from there), or None
    divergence : the plant's message
    """

    outputs: np.ndarray
    inputs: np.ndarray
    estimates: np.ndarray
    solve_seconds: np.ndarray
    status: np.ndarray
    diverged_at: int | None = None
    divergence: str = ""


class LinearPlant:
    """A ROM used as the plant (tests, and a model-error-free baseline)."""

    def __init__(self, rom, x0=None):
        self.rom = rom
        self.x = np.zeros(rom.r) if x0 is None else np.asarray(x0, float)
        self._u = np.zeros(rom.m)

    def output(self) -> np.ndarray:
        return self.rom.C @ self.x + self.rom.D @ self._u

    def step(self, u: np.ndarray) -> None:
        self.x = self.rom.A @ self.x + self.rom.B @ u
        self._u = np.asarray(u, float)


def run_closed_loop(plant: Plant, mpc: MPC, gain: np.ndarray, reference: np.ndarray, steps: int,
                    progress: Callable[[int], None] = lambda k: None, disturbance_gain: float = 0.0,
                    previous_input: str = "applied", observer_timing: str = "predictor") -> LoopLog:
    """Track ``reference`` (p, steps + T + 1), columns indexed by time step, for ``steps`` steps.

    Parameters
    ----------
    disturbance_gain : in [0, 1); 0 is the study's loop, > 0 adds the output-disturbance estimate above
        (predictor timing only)
    previous_input : "applied" (``u_{-1}`` of each solve is the input applied last step, the paper's
        equations) or "zero" (the study's loop)
    observer_timing : "predictor" (above) or "current": the estimate seeding step k is
        ``x^_k = A x^_{k-1} + B u_{k-1} + L (y_k - C x^_{k-1} - D u_{k-1})`` from ``x^_{-1} = 0, u_{-1} = 0``,
        the study's loop

    Returns
    -------
    LoopLog ; ``estimates[:, k]`` is the estimate that seeded step k
    """
    if not 0.0 <= disturbance_gain < 1.0:
        raise InvalidArgument(f"disturbance_gain must be in [0, 1), got {disturbance_gain}")
    if previous_input not in ("applied", "zero") or observer_timing not in ("predictor", "current"):
        raise InvalidArgument(f"previous_input {previous_input!r} / observer_timing {observer_timing!r} unknown")
    if disturbance_gain and observer_timing != "predictor":
        raise InvalidArgument("the disturbance estimate needs observer_timing 'predictor'")
    rom, horizon = mpc.rom, mpc.T
    if reference.shape[1] < steps + horizon + 1:
        raise InvalidArgument(f"the reference needs {steps + horizon + 1} columns, has {reference.shape[1]}")
    current = observer_timing == "current"
    y = np.full((rom.p, steps + 1), np.nan)
    u = np.full((rom.m, steps), np.nan)
    xh = np.full((rom.r, steps + 1), np.nan)
    xh[:, 0] = 0.0
    secs = np.full(steps, np.nan)
    status = np.ones(steps, np.int8)
    u_prev = np.zeros(rom.m)
    zero_u = np.zeros(rom.m)
    d = np.zeros(rom.p)
    a_lc, b_ld = rom.A - gain @ rom.C, rom.B - gain @ rom.D
    for k in range(steps):
        y[:, k] = plant.output()
        if current:  # the innovation of y_k against the previous estimate
            xh[:, k] = (a_lc @ xh[:, k - 1] + b_ld @ u[:, k - 1] if k else 0.0) + gain @ y[:, k]
        failures = mpc.stats.failures
        t0 = time.perf_counter()
        plan = mpc.solve(xh[:, k], reference[:, k + 1:k + 1 + horizon] - d[:, None],
                         u_prev if previous_input == "applied" else zero_u)
        secs[k] = time.perf_counter() - t0
        status[k] = 0 if mpc.stats.failures > failures else 1
        u[:, k] = plan[:, 0]
        try:
            plant.step(u[:, k])
        except SimulationDiverged as exc:  # the controller destabilized the robot: a result, not a crash
            return LoopLog(y, u, xh, secs, status, diverged_at=k, divergence=str(exc))
        if disturbance_gain:
            d += disturbance_gain * (y[:, k] - d - rom.C @ xh[:, k] - rom.D @ u[:, k])
        if not current:
            xh[:, k + 1] = a_lc @ xh[:, k] + b_ld @ u[:, k] + gain @ (y[:, k] - d)
        u_prev = u[:, k]
        progress(k)
    y[:, steps] = plant.output()
    if current:
        xh[:, steps] = a_lc @ xh[:, steps - 1] + b_ld @ u[:, steps - 1] + gain @ y[:, steps]
    return LoopLog(y, u, xh, secs, status)
