"""The closed loop: plant -> controller -> plant, one step per sample.

At step k the plant's outputs go to the :class:`~eelrom.control.controller.Controller`
(observer and MPC, with the reference ``y*_{k+1..k+T}``), and its input ``u_k`` drives the plant.
A plant with a ``measure()`` method (a :class:`~eelrom.control.rig.Rig`) gives the controller
that instead of its true ``output()``; the log keeps both. The controller's docstring gives the
observer timings and the optional disturbance estimate.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable, Protocol

import numpy as np

from ..errors import InvalidArgument, SimulationDiverged
from .controller import Controller


class Plant(Protocol):
    def output(self) -> np.ndarray: ...  # centered outputs (p,)
    def step(self, u: np.ndarray) -> None: ...


@dataclass
class LoopLog:
    """Everything a closed-loop run records.

    Attributes
    ----------
    outputs : (p, K + 1) the plant's true centered outputs y_0 .. y_K
    measurements : (p, K + 1) what the controller was given (equal to outputs without a rig)
    inputs : (m, K) commanded inputs u_0 .. u_{K-1}
    estimates : (r, K + 1) observer states
    solve_seconds : (K,)
    status : (K,) 1 solved, 0 failed (shifted previous plan applied)
    diverged_at : step at which the plant diverged (arrays are NaN from there), or None
    divergence : the plant's message
    """

    outputs: np.ndarray
    measurements: np.ndarray
    inputs: np.ndarray
    estimates: np.ndarray
    solve_seconds: np.ndarray
    status: np.ndarray
    diverged_at: int | None = None
    divergence: str = ""


class LinearPlant:
    """A ROM used as the plant (tests, and a model-error-free baseline).

    Parameters
    ----------
    rom : LinearROM
    x0 : (r,) initial state; None: zero
    """

    def __init__(self, rom, x0=None):
        self.rom = rom
        self.x = np.zeros(rom.r) if x0 is None else np.asarray(x0, float)
        self._u = np.zeros(rom.m)

    def output(self) -> np.ndarray:
        """``C x + D u`` (p,) with the last applied input.

        Returns
        -------
        (p,) ndarray
        """
        return self.rom.C @ self.x + self.rom.D @ self._u

    def step(self, u: np.ndarray) -> None:
        """``x <- A x + B u``."""
        self.x = self.rom.A @ self.x + self.rom.B @ u
        self._u = np.asarray(u, float)


def run_loop(plant: Plant, controller: Controller, steps: int,
                    progress: Callable[[int], None] = lambda k: None) -> LoopLog:
    """Step ``controller`` against ``plant`` for ``steps`` steps from the controller's step 0.

    Parameters
    ----------
    plant : anything with ``output() -> (p,)`` and ``step(u (m,))``; a ``measure() -> (p,)``
        method, where present, gives what the controller sees
    controller : Controller, reset to step 0 here; its reference must cover ``steps + T + 1`` columns
    steps : K
    progress : called with k after each step

    Returns
    -------
    LoopLog
        ``estimates[:, k]`` is the estimate that seeded step k.

    Examples
    --------
    >>> from eelrom.control import MPC
    >>> from eelrom.estimation import luenberger_gain
    >>> from eelrom.rom import LinearROM
    >>> rom = LinearROM(A=[[0.9]], B=[[0.1, -0.1]], C=[[1.0]], D=np.zeros((1, 2)), dt=0.01)
    >>> mpc = MPC(rom, horizon=20, output_weights=1.0, input_weight=1e-4, rate_weight=0.0, u_max=2.0)
    >>> ctl = Controller(mpc, luenberger_gain(rom, [0.5]), reference=np.ones((1, 81)))
    >>> log = run_loop(LinearPlant(rom), ctl, 60)
    >>> round(float(log.outputs[0, -1]), 3), log.inputs.shape
    (1.0, (2, 60))
    """
    mpc, rom = controller.mpc, controller.rom
    if controller.reference.shape[1] < steps + mpc.T + 1:
        raise InvalidArgument(f"the reference needs {steps + mpc.T + 1} columns, has {controller.reference.shape[1]}")
    controller.reset()
    measure = getattr(plant, "measure", plant.output)
    y = np.full((rom.p, steps + 1), np.nan)
    ym = np.full((rom.p, steps + 1), np.nan)
    u = np.full((rom.m, steps), np.nan)
    xh = np.full((rom.r, steps + 1), np.nan)
    secs = np.full(steps, np.nan)
    status = np.ones(steps, np.int8)
    for k in range(steps):
        y[:, k], ym[:, k] = plant.output(), measure()
        u[:, k] = controller.step(ym[:, k])
        xh[:, k], secs[k], status[k] = controller.estimate, controller.last_seconds, controller.last_solved
        try:
            plant.step(u[:, k])
        except SimulationDiverged as exc:  # the controller destabilized the robot: a result, not a crash
            return LoopLog(y, ym, u, xh, secs, status, diverged_at=k, divergence=str(exc))
        progress(k)
    y[:, steps], ym[:, steps] = plant.output(), measure()
    xh[:, steps] = controller.next_estimate(ym[:, steps])
    return LoopLog(y, ym, u, xh, secs, status)
