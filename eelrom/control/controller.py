"""The reduced-order controller as deployed: observer and MPC, one control period per call.

:class:`Controller` holds a ROM's observer gain and its :class:`~eelrom.control.mpc.MPC`,
the reference, and the loop's state (estimate, previous input, disturbance estimate). Each
:meth:`Controller.step` takes the outputs measured at step ``k`` and returns the input
``u_k`` to apply, inside the bounds and on the antagonistic map. The closed loop of the
study (:func:`eelrom.control.loop.run_loop`) and ``eelrom serve`` step the same object.

Timing (``observer_timing``): ``"predictor"`` seeds step k with
``x^_k = A x^_{k-1} + B u_{k-1} + L (y_{k-1} - C x^_{k-1} - D u_{k-1})``, built from outputs up
to ``k - 1``; ``"current"`` also uses ``y_k``: with a ``filter_gain`` M (a Kalman filter's
measurement update) the prediction is corrected by ``M (y_k - C x^ - d^ - D u_{k-1})``, else
by the study's loop's recursion (``x^_k = A x^_{k-1} + B u_{k-1} + L (y_k - C x^_{k-1} - D u_{k-1})``).
With a ``disturbance`` estimator (:mod:`eelrom.control.disturbance`: a constant, or a constant
and a sinusoid) an output disturbance ``d^`` is estimated beside the state from the same
residual; the observer then works on ``y - d^`` and the MPC tracks ``y* - d^`` over its horizon
(offset-free MPC; with current timing only through a filter gain). With a ``guard``
(:mod:`eelrom.control.guard`) the controller backs off, or stops, when its measured tracking is
worse than zero input.
"""

from __future__ import annotations

import time
from typing import Callable

import numpy as np

from ..errors import InvalidArgument
from .disturbance import OutputDisturbance, joint_error_radius
from .guard import HarmGuard
from .mpc import MPC


class Controller:
    """Observer + MPC on a ROM, tracking a reference sampled at the ROM's ``dt``.

    Parameters
    ----------
    mpc : MPC
    gain : (r, p) observer gain
    reference : (p, K) centered reference; column k is the target of step k (held beyond K)
    neutral_output : (p,) subtracted from every measurement (the plant's outputs at rest);
        zero when the plant sends centered outputs
    disturbance : the output-disturbance estimator (:class:`~eelrom.control.disturbance.OutputDisturbance`,
        its gain already set); None: none. Refused when it and ``gain`` together are unstable
    previous_input : ``"applied"`` (each solve's ``u_{-1}`` is the last applied input) or
        ``"zero"`` (the study's loop)
    observer_timing : ``"predictor"`` or ``"current"`` (above)
    filter_gain : (r + p n, p) the measurement update of the state and of the disturbance's model
        state (:func:`~eelrom.control.disturbance.joint_kalman_gains`' M), used with current
        timing; None: the study's recursion with ``gain``
    guard : a :class:`~eelrom.control.guard.HarmGuard` watching the measurements; None: none
    backed_off : ``backed_off(factor)`` gives the MPC with input and rate weights ``factor`` times
        larger, which the guard switches to (needed with a guard)

    Attributes
    ----------
    k : the step the next call serves
    estimate : (r,) the estimate that seeded the last solve
    last_seconds : wall time of the last :meth:`step` (observer, QP and mapping)
    last_solved : False when the last QP failed and the shifted previous plan was applied
    held : True: every step applies the safe input (zero pressure) and the observer runs on; set
        when a check before deployment found the controller no better than zero input

    Examples
    --------
    >>> from eelrom.control import MPC, Controller
    >>> from eelrom.estimation import luenberger_gain
    >>> from eelrom.rom import LinearROM
    >>> rom = LinearROM(A=[[0.9]], B=[[0.1, -0.1]], C=[[1.0]], D=np.zeros((1, 2)), dt=0.01)
    >>> mpc = MPC(rom, horizon=20, output_weights=1.0, input_weight=1e-4, rate_weight=0.0, u_max=2.0)
    >>> ctl = Controller(mpc, luenberger_gain(rom, [0.5]), reference=np.ones((1, 100)))
    >>> x = 0.0
    >>> for _ in range(60):  # the ROM itself as the plant
    ...     u = ctl.step(np.array([x]))
    ...     x = 0.9 * x + 0.1 * (u[0] - u[1])
    >>> round(float(x), 3)
    1.0
    """

    def __init__(self, mpc: MPC, gain: np.ndarray, reference: np.ndarray, *, neutral_output=None,
                 disturbance: OutputDisturbance | None = None, previous_input: str = "applied",
                 observer_timing: str = "predictor", filter_gain: np.ndarray | None = None,
                 guard: HarmGuard | None = None, backed_off: Callable[[float], MPC] | None = None):
        rom = mpc.rom
        if previous_input not in ("applied", "zero") or observer_timing not in ("predictor", "current"):
            raise InvalidArgument(f"previous_input {previous_input!r} / observer_timing {observer_timing!r} unknown")
        disturbance = disturbance or OutputDisturbance(rom.p)
        if disturbance.active and observer_timing == "current" and filter_gain is None:
            raise InvalidArgument("a disturbance estimate with observer_timing 'current' needs a filter gain "
                                  "(control.observer: kalman)")
        reference = np.asarray(reference, float)
        if reference.ndim != 2 or reference.shape[0] != rom.p or reference.shape[1] < 1:
            raise InvalidArgument(f"the reference must be (p, K) with p = {rom.p}, got {reference.shape}")
        self.mpc, self.rom, self.gain, self.reference = mpc, rom, np.asarray(gain, float), reference
        if self.gain.shape != (rom.r, rom.p):
            raise InvalidArgument(f"the observer gain must be (r, p) = ({rom.r}, {rom.p}), got {self.gain.shape}")
        self.neutral_output = np.zeros(rom.p) if neutral_output is None else np.asarray(neutral_output, float)
        if disturbance.active and (radius := joint_error_radius(rom, self.gain, disturbance)) >= 1:
            raise InvalidArgument(f"the observer and the disturbance estimate are unstable together (their joint "
                                  f"error dynamics have spectral radius {radius:.4g}); design them jointly "
                                  "(control.observer: kalman) or lower control.disturbance_gain")
        self.disturbance, self.previous_input = disturbance, previous_input
        if guard is not None and guard.window and backed_off is None:
            raise InvalidArgument("a harm guard needs backed_off, the MPC with larger weights")
        self.guard, self._backed_off, self._nominal_mpc = guard, backed_off, mpc
        self.held = False
        self.current = observer_timing == "current"
        self.filter_gain = None if filter_gain is None else np.asarray(filter_gain, float)
        if self.filter_gain is not None and self.filter_gain.shape != (rom.r + len(disturbance.z), rom.p):
            raise InvalidArgument(f"the filter gain must be (r + p n, p) = ({rom.r + len(disturbance.z)}, {rom.p}), "
                                  f"got {self.filter_gain.shape}")
        self._a_lc, self._b_ld = rom.A - self.gain @ rom.C, rom.B - self.gain @ rom.D
        self.reset()

    @property
    def dt(self) -> float:
        """The control period (s), the ROM's sampling time."""
        return float(self.rom.dt)

    @property
    def qp_failures(self) -> int:
        """QP failures since the last :meth:`reset`, over every MPC the guard switched to."""
        return self._earlier_failures + self.mpc.stats.failures

    @property
    def safe_input(self) -> np.ndarray:
        """The input a plant gets when the loop cannot be trusted: zero pressure, (m,)."""
        return np.zeros(self.rom.m)

    def reset(self, k: int = 0) -> None:
        """Start over at step ``k``: zero estimate, zero previous input and disturbance estimate.

        Examples
        --------
        >>> from eelrom.rom import LinearROM
        >>> ctl = Controller(MPC(LinearROM([[0.5]], [[1.0]], [[1.0]], [[0.0]], 0.01), horizon=5,
        ...                      output_weights=1.0, input_weight=0.0, rate_weight=0.0, u_max=1.0,
        ...                      antagonistic=False), np.array([[0.1]]), np.zeros((1, 10)))
        >>> ctl.reset(k=3); ctl.k, float(ctl.estimate[0])
        (3, 0.0)
        """
        rom = self.rom
        self.k = int(k)
        self.estimate = np.zeros(rom.r)
        self._seed = np.zeros(rom.r)  # predictor: x^_k before y_k; current: x^_{k-1}
        self._u_prev = np.zeros(rom.m)
        self.disturbance.reset()
        if self.guard is not None:
            self.guard.reset()
            self.mpc = self._nominal_mpc
        self._earlier_failures = 0
        self._started = False
        self.last_seconds, self.last_solved = 0.0, True
        self.mpc.reset()

    def window(self, k: int) -> np.ndarray:
        """The reference ``y*_{k+1} .. y*_{k+T}`` (p, T), the last column held beyond the reference.

        Returns
        -------
        (p, T) array

        Examples
        --------
        >>> from eelrom.rom import LinearROM
        >>> ctl = Controller(MPC(LinearROM([[0.5]], [[1.0]], [[1.0]], [[0.0]], 0.01), horizon=3,
        ...                      output_weights=1.0, input_weight=0.0, rate_weight=0.0, u_max=1.0,
        ...                      antagonistic=False), np.array([[0.1]]), np.arange(4.0)[None, :])
        >>> ctl.window(1)
        array([[2., 3., 3.]])
        """
        end = k + 1 + self.mpc.T
        if end <= self.reference.shape[1]:
            return self.reference[:, k + 1:end]
        return self.reference[:, np.minimum(np.arange(k + 1, end), self.reference.shape[1] - 1)]

    def next_estimate(self, y: np.ndarray | None = None) -> np.ndarray:
        """The estimate that would seed the next step: known already with predictor timing; with
        current timing it takes that step's (centered) outputs ``y`` (p,).

        Returns
        -------
        (r,) array

        Examples
        --------
        >>> from eelrom.rom import LinearROM
        >>> ctl = Controller(MPC(LinearROM([[0.5]], [[1.0]], [[1.0]], [[0.0]], 0.01), horizon=5,
        ...                      output_weights=1.0, input_weight=0.0, rate_weight=0.0, u_max=1.0,
        ...                      antagonistic=False), np.array([[0.1]]), np.full((1, 10), 0.5))
        >>> u = ctl.step(np.zeros(1))
        >>> ctl.next_estimate().round(3)  # 0.5 * 0 + u_0 + 0.1 * (0 - 0)
        array([0.5])
        """
        if not self.current:
            return self._seed.copy()
        y = np.asarray(y, float) - self.neutral_output
        if self.filter_gain is not None:
            return self._filtered(y)[0]
        return self._a_lc @ self._seed + self._b_ld @ self._u_prev + self.gain @ y

    def _filtered(self, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The filter's correction by step k's centered outputs ``y`` (p,): the state (r,) and the
        disturbance's model state (p n,) given outputs up to ``y_k``."""
        rom, dist = self.rom, self.disturbance
        residual = y - rom.C @ self._seed - dist.current - rom.D @ self._u_prev
        correction = self.filter_gain @ residual
        return self._seed + correction[:rom.r], dist.z + correction[rom.r:]

    def _watch(self, y: np.ndarray) -> None:
        """Give the guard step k's centered outputs; on harm, larger weights and a fresh disturbance."""
        if self.guard is None or not self.guard.observe(y, self.reference[:, min(self.k, self.reference.shape[1] - 1)]):
            return
        if not self.guard.stopped:
            self._earlier_failures += self.mpc.stats.failures
            self.mpc = self._backed_off(self.guard.factor)
            self.mpc.reset()
        if self.guard.harmed:
            self.disturbance.reset()

    def step_of(self, t: float) -> int:
        """The step ``round(t / dt)`` of a plant's time ``t`` (s); InvalidArgument, naming ``t``, for a
        time outside the reference (before 0 or after its last sample).

        Returns
        -------
        int

        Examples
        --------
        >>> from eelrom.rom import LinearROM
        >>> ctl = Controller(MPC(LinearROM([[0.5]], [[1.0]], [[1.0]], [[0.0]], 0.01), horizon=3,
        ...                      output_weights=1.0, input_weight=0.0, rate_weight=0.0, u_max=1.0,
        ...                      antagonistic=False), np.array([[0.1]]), np.zeros((1, 10)))
        >>> ctl.step_of(0.0304)
        3
        """
        last = self.reference.shape[1] - 1
        steps = t / self.dt if np.isfinite(t) else np.nan
        if not -0.5 <= steps < last + 0.5:
            raise InvalidArgument(f"t = {t!r} s is outside the reference, which covers steps 0..{last} "
                                  f"(0..{last * self.dt:g} s at dt = {self.dt:g} s)")
        return int(round(steps))

    def step(self, y: np.ndarray, t: float | None = None) -> np.ndarray:
        """One control period: the outputs ``y`` (p,) measured at step k in, the input ``u_k`` (m,) out.

        ``t`` (s), when given, sets k to ``round(t / dt)`` (a plant's clock); otherwise k counts
        the calls. Raises :class:`~eelrom.errors.InvalidArgument` for a wrong-sized or non-finite
        ``y`` and leaves the state as it was.

        Returns
        -------
        (m,) array
            Within the MPC's bounds, antagonistic pairs opposite.

        Examples
        --------
        >>> from eelrom.rom import LinearROM
        >>> ctl = Controller(MPC(LinearROM([[0.5]], [[1.0]], [[1.0]], [[0.0]], 0.01), horizon=5,
        ...                      output_weights=1.0, input_weight=0.0, rate_weight=0.0, u_max=1.0,
        ...                      antagonistic=False), np.array([[0.1]]), np.full((1, 10), 0.5))
        >>> ctl.step(np.zeros(1)).round(3)  # y = 0.5 after one step needs u = 0.5
        array([0.5])
        """
        y = np.asarray(y, float)
        if y.shape != (self.rom.p,):
            raise InvalidArgument(f"y must have the ROM's {self.rom.p} outputs, got shape {y.shape}")
        if not np.isfinite(y).all():
            raise InvalidArgument(f"y has {int((~np.isfinite(y)).sum())} non-finite values (first at index "
                                  f"{int(np.flatnonzero(~np.isfinite(y))[0])})")
        k = self.k if t is None else self.step_of(t)
        t0 = time.perf_counter()
        self.k = k
        rom, y = self.rom, y - self.neutral_output
        if not self.held:
            self._watch(y)
        if self.current and self.filter_gain is not None:  # the prediction corrected by y_k
            self.estimate, self.disturbance.z = self._filtered(y)
        elif self.current:  # the study's recursion: the innovation of y_k against the previous estimate
            prev = self._a_lc @ self._seed + self._b_ld @ self._u_prev if self._started else 0.0
            self.estimate = prev + self.gain @ y
        else:
            self.estimate = self._seed
        failures = self.mpc.stats.failures
        d = self.disturbance.current
        if self.held or (self.guard is not None and self.guard.stopped):  # held, or harm at the largest weights
            u = self.safe_input
        else:
            plan = self.mpc.solve(self.estimate, self.window(self.k) - self.disturbance.window(self.mpc.T),
                                  self._u_prev if self.previous_input == "applied" else np.zeros(rom.m))
            u = plan[:, 0].copy()
        self.last_solved = self.mpc.stats.failures == failures
        if self.current and self.filter_gain is not None:
            self._seed = rom.A @ self.estimate + rom.B @ u
            self.disturbance.predict()
        elif self.current:
            self._seed = self.estimate
        else:
            if self.disturbance.active:
                self.disturbance.update(y - d - rom.C @ self.estimate - rom.D @ u)
            self._seed = self._a_lc @ self.estimate + self._b_ld @ u + self.gain @ (y - d)
        self._u_prev, self._started = u, True
        self.k += 1
        self.last_seconds = time.perf_counter() - t0
        return u
