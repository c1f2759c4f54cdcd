"""A plant in its own process, paced in real time: measure, ask the controller, apply, step.

Tick k is due at ``t_0 + k dt``. The plant sends the outputs it measures then, waits for the
input (at most ``timeout``), applies it over the step and advances its model. Recorded per
step: the round trip (send to reply), whether it missed the deadline (reply later than
``deadline`` after the send, or none: the plant then holds the safe input, zero pressure),
and whether the whole cycle overran the next tick (the model's own step included).
"""

from __future__ import annotations

import gc
import time
from dataclasses import dataclass

import numpy as np

from ..control.loop import Plant
from ..errors import EelromError, SimulationDiverged
from .client import Client, NoReply, wait_for_server


@dataclass
class PlantLog:
    """Everything a paced plant run records.

    Attributes
    ----------
    outputs : (p, K + 1) outputs as measured (sent to the controller)
    inputs : (m, K) inputs applied
    round_trip : (K,) seconds from sending y_k to receiving u_k (NaN: no reply)
    missed : (K,) bool, the reply came after the deadline or not at all
    safe : (K,) bool, the controller sent the safe input
    overrun : (K,) bool, step k's cycle ended after tick k + 1 was due
    step_seconds : (K,) the plant model's own step time
    controller_ms : (K,) the controller's step time as it reported it
    diverged_at : step at which the model diverged, or None
    """

    outputs: np.ndarray
    inputs: np.ndarray
    round_trip: np.ndarray
    missed: np.ndarray
    safe: np.ndarray
    overrun: np.ndarray
    step_seconds: np.ndarray
    controller_ms: np.ndarray
    diverged_at: int | None = None

    def summary(self) -> dict:
        """Median and 99th percentile round trip (ms), missed deadlines, overruns, safe inputs.

        Returns
        -------
        dict
        """
        rt = self.round_trip[np.isfinite(self.round_trip)]
        q = (lambda a, x: float(1e3 * np.percentile(a, x)) if len(a) else float("nan"))
        ctl = self.controller_ms[np.isfinite(self.controller_ms)]
        return {"steps": len(self.round_trip), "round_trip_ms_median": q(rt, 50), "round_trip_ms_p99": q(rt, 99),
                "controller_ms_median": float(np.median(ctl)) if len(ctl) else float("nan"),
                "controller_ms_p99": float(np.percentile(ctl, 99)) if len(ctl) else float("nan"),
                "missed": int(self.missed.sum()), "overruns": int(self.overrun.sum()), "safe": int(self.safe.sum()),
                "plant_step_ms_median": float(1e3 * np.median(self.step_seconds))}


class RemoteError(EelromError):
    """The controller refused the plant's requests (sizes that do not match, a wrong token)."""


def run_paced(plant: Plant, client: Client, steps: int, dt: float, *, deadline: float | None = None,
              pace: bool = True, connect_seconds: float = 10.0) -> PlantLog:
    """Run ``plant`` for ``steps`` ticks of ``dt`` against the controller ``client`` talks to.

    Parameters
    ----------
    plant : ``output()`` (p,) as measured, ``step(u)``
    deadline : seconds a reply may take (default ``dt``)
    pace : False runs the ticks back to back (no real-time clock)
    connect_seconds : how long to wait for the controller's hello

    Returns
    -------
    PlantLog

    Raises
    ------
    RemoteError
        When the controller's sizes differ from the plant's, or it refuses a request.
    """
    deadline = dt if deadline is None else deadline
    hello = wait_for_server(client, connect_seconds)
    if hello.get("type") == "error":
        raise RemoteError(f"the controller refused the plant: {hello['field']}: {hello['message']}")
    y0 = np.asarray(plant.output(), float)
    if hello["p"] != len(y0):
        raise RemoteError(f"the controller's ROM has {hello['p']} outputs, the plant {len(y0)}")
    if abs(hello["dt"] - dt) > 1e-12 * max(dt, 1.0):
        raise RemoteError(f"the controller runs at dt = {hello['dt']:g} s, the plant at {dt:g} s")
    m = hello["m"]
    y = np.full((len(y0), steps + 1), np.nan)
    u = np.full((m, steps), np.nan)
    rt, ctl_ms, step_s = (np.full(steps, np.nan) for _ in range(3))
    missed, safe, overrun = (np.zeros(steps, bool) for _ in range(3))
    gc.freeze()  # the loaded libraries' objects out of the collector's way: no long collection mid-loop
    t0 = time.perf_counter()
    for k in range(steps):
        if pace:
            wait = t0 + k * dt - time.perf_counter()
            if wait > 0:
                time.sleep(wait)
        y[:, k] = plant.output()
        sent = time.perf_counter()
        try:
            reply = client.measure(y[:, k], k * dt, k)
        except NoReply:
            reply = None
        got = time.perf_counter()
        if reply is None:
            missed[k], u[:, k] = True, 0.0
        elif reply.get("type") == "error":
            raise RemoteError(f"the controller refused step {k}: {reply['field']}: {reply['message']}")
        else:
            rt[k], ctl_ms[k] = got - sent, reply.get("step_ms", np.nan)
            missed[k], safe[k], u[:, k] = got - sent > deadline, bool(reply.get("safe")), reply["u"]
        try:
            plant.step(u[:, k])
        except SimulationDiverged:
            return PlantLog(y, u, rt, missed, safe, overrun, step_s, ctl_ms, diverged_at=k)
        step_s[k] = time.perf_counter() - got
        overrun[k] = time.perf_counter() > t0 + (k + 1) * dt
    y[:, steps] = plant.output()
    return PlantLog(y, u, rt, missed, safe, overrun, step_s, ctl_ms)
