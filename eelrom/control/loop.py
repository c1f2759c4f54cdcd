"""The closed loop: plant -> controller -> plant, one step per sample.

At step k the plant's centered outputs ``y_k`` go to the :class:`~eelrom.control.controller.Controller`
(observer and MPC, with the reference ``y*_{k+1..k+T}``), and its input ``u_k`` drives the plant.
The controller's docstring gives the observer timings and the optional disturbance estimate.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable, Protocol

import numpy as np

from ..errors import InvalidArgument, SimulationDiverged
from .controller import Controller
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
    disturbance_gain, previous_input, observer_timing : as :class:`~eelrom.control.controller.Controller`
        (0, "applied", "predictor": the paper's equations; the study's loop: "zero", "current")

    Returns
    -------
    LoopLog ; ``estimates[:, k]`` is the estimate that seeded step k
    """
    if reference.shape[1] < steps + mpc.T + 1:
        raise InvalidArgument(f"the reference needs {steps + mpc.T + 1} columns, has {reference.shape[1]}")
    ctl = Controller(mpc, gain, reference, disturbance_gain=disturbance_gain, previous_input=previous_input,
                     observer_timing=observer_timing)
    rom = mpc.rom
    y = np.full((rom.p, steps + 1), np.nan)
    u = np.full((rom.m, steps), np.nan)
    xh = np.full((rom.r, steps + 1), np.nan)
    secs = np.full(steps, np.nan)
    status = np.ones(steps, np.int8)
    for k in range(steps):
        y[:, k] = plant.output()
        u[:, k] = ctl.step(y[:, k])
        xh[:, k], secs[k], status[k] = ctl.estimate, ctl.last_seconds, ctl.last_solved
        try:
            plant.step(u[:, k])
        except SimulationDiverged as exc:  # the controller destabilized the robot: a result, not a crash
            return LoopLog(y, u, xh, secs, status, diverged_at=k, divergence=str(exc))
        progress(k)
    y[:, steps] = plant.output()
    xh[:, steps] = ctl.next_estimate(y[:, steps])
    return LoopLog(y, u, xh, secs, status)
