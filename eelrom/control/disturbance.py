"""Output-disturbance models of offset-free MPC: a constant, or a constant and a sinusoid.

The controller explains what its ROM does not by an output disturbance ``d_k`` (p,), one
copy of the same small linear model per output: ``d_k = Z_k e``, ``Z_{k+1} = Z_k F^T`` with
``Z`` (p, n). The ``constant`` model (n = 1, ``F = 1``) is the classic offset-free MPC. The
``periodic`` model (n = 3) adds a sinusoid of known frequency f to the constant,
``F = blkdiag(1, R(2 pi f dt))`` with R a rotation and ``e = (1, 1, 0)``: by the internal model
principle a loop that contains it tracks a reference of frequency f with no steady error
whatever the plant's gain and phase at f, which is what a robot as built gets wrong (a
softer silicone, a regulator's lag).

Estimation, at step k with the residual ``eps_k = y_k - d_k - C x_k - D u_k`` of the
observer's estimate, is ``z_{k+1} = F z_k + K eps_k`` for the stacked state ``z`` of all
outputs. On its own, each output's gain puts every eigenvalue of its error dynamics at
``1 - g`` (``g`` the disturbance gain; Ackermann's formula). Beside a state observer the two
estimators share one residual, and their joint error dynamics can be unstable even when each
alone is stable: :func:`joint_kalman_gains` designs both at once as one steady-state Kalman
estimator of the augmented model (its predictor's gains, and its filter's gain, which also uses
``y_k``), and :func:`joint_error_radius` measures any pair. The MPC predicts the disturbance
over its horizon, ``d_{k+i} = E F^i z_k``, and tracks ``y* - d``.
"""

from __future__ import annotations

import numpy as np

from ..errors import InvalidArgument


def rotation(angle: float) -> np.ndarray:
    """The 2 x 2 rotation by ``angle`` (rad).

    Returns
    -------
    (2, 2) array
    """
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, -s], [s, c]])


def ackermann_gain(f: np.ndarray, e: np.ndarray, pole: float) -> np.ndarray:
    """``l'`` (n,) with every eigenvalue of ``F - l' e^T`` at ``pole`` (a single-output observer).

    Returns
    -------
    (n,) array

    Examples
    --------
    >>> f = np.diag([1.0, 0.5])
    >>> l = ackermann_gain(f, np.array([1.0, 1.0]), 0.2)
    >>> sorted(np.linalg.eigvals(f - np.outer(l, [1.0, 1.0])).real.round(6).tolist())
    [0.2, 0.2]
    """
    n = len(e)
    obs = np.vstack([e @ np.linalg.matrix_power(f, i) for i in range(n)])
    if np.linalg.matrix_rank(obs) < n:
        raise InvalidArgument("the disturbance model is not observable from its output")
    phi = np.linalg.matrix_power(f - pole * np.eye(n), n)  # (F - pole I)^n
    return phi @ np.linalg.solve(obs, np.eye(n)[:, -1])


class OutputDisturbance:
    """The disturbance estimate of one controller (module docstring).

    The state ``z`` (p n,) stacks each output's model state; ``d = E z`` and ``z_{k+1} = F z_k``
    with ``F = I_p (x) F_1``, ``E = I_p (x) e^T``. :meth:`update` adds ``K eps`` for a gain ``K``
    (p n, p): by default each output's own Ackermann gain, ``I_p (x) F_1 l``; a joint estimator
    (:func:`augmented_kalman_gain`) gives a full one.

    Parameters
    ----------
    p : outputs
    gain : g in [0, 1) of :meth:`set_gain`; 0: no estimate (d stays zero) until a gain is set
    frequency : the sinusoid's frequency (Hz) of the periodic model; None: the constant model
    dt : the control period (s)
    decay : factor on F per step, at most 1: below 1 the model forgets (a leaky integrator), which
        keeps a constant disturbance apart from a ROM mode at 1 (a body free to pivot)

    Examples
    --------
    >>> dist = OutputDisturbance(1, 0.5, frequency=1.0, dt=0.01)
    >>> t = 0.01 * np.arange(400)
    >>> for k in range(400):  # the residual of a disturbance 1 + sin(2 pi t) that the model misses
    ...     dist.update(np.array([1.0 + np.sin(2 * np.pi * t[k])]) - dist.current)
    >>> round(float(dist.current[0]), 6), round(float(1.0 + np.sin(2 * np.pi * 4.0)), 6)
    (1.0, 1.0)
    """

    def __init__(self, p: int, gain: float = 0.0, frequency: float | None = None, dt: float = 1.0,
                 decay: float = 1.0):
        if frequency is not None and not 0 < frequency * dt < 0.5:
            raise InvalidArgument(f"a periodic disturbance of {frequency} Hz is not below the Nyquist frequency "
                                  f"{0.5 / dt:g} Hz")
        self.p, self.frequency = p, frequency
        if frequency is None:
            f1, e = np.ones((1, 1)), np.ones(1)
        else:
            f1 = np.zeros((3, 3))
            f1[0, 0], f1[1:, 1:] = 1.0, rotation(2 * np.pi * frequency * dt)
            e = np.array([1.0, 1.0, 0.0])
        if not 0 < decay <= 1:
            raise InvalidArgument(f"the disturbance model's decay must be in (0, 1], got {decay}")
        f1 = decay * f1
        self.n = len(e)
        self.F = np.kron(np.eye(p), f1)
        self.E = np.kron(np.eye(p), e[None, :])
        self._w = np.zeros((0, self.n))  # e^T F_1^i over the horizon, made by the first window()
        self._f1, self._e = f1, e
        self.set_gain(gain)
        self.reset()

    def set_gain(self, gain: float) -> None:
        """Each output's own gain, its error dynamics' eigenvalues all at ``1 - gain`` (0: no estimate)."""
        if not 0.0 <= gain < 1.0:
            raise InvalidArgument(f"disturbance_gain must be in [0, 1), got {gain}")
        own = ackermann_gain(self._f1, self._e, 1.0 - gain) if gain else np.zeros(self.n)
        self.K = np.kron(np.eye(self.p), own[:, None])  # (p n, p)

    @property
    def active(self) -> bool:
        """Whether the residual moves the estimate (a nonzero gain)."""
        return bool(np.any(self.K))

    def reset(self) -> None:
        """Zero disturbance."""
        self.z = np.zeros(self.p * self.n)

    @property
    def current(self) -> np.ndarray:
        """``d_k`` (p,)."""
        return self.E @ self.z

    def window(self, horizon: int) -> np.ndarray:
        """The predicted ``d_{k+1} .. d_{k+T}`` (p, T).

        Returns
        -------
        (p, T) array
        """
        z = self.z.reshape(self.p, self.n)
        if self.n == 1:
            return np.repeat(z, horizon, axis=1)
        if self._w.shape[0] != horizon:
            rows, v = [], self._e.copy()
            for _ in range(horizon):
                v = v @ self._f1
                rows.append(v)
            self._w = np.stack(rows)  # (T, n): row i-1 is e^T F_1^i
        return z @ self._w.T

    def update(self, residual: np.ndarray) -> None:
        """Take the residual (p,) of step k: ``z <- F z + K residual``."""
        if self.active:
            self.z = self.F @ self.z + self.K @ residual

    def predict(self) -> None:
        """One step of the model alone, ``z <- F z`` (after a filter's correction of ``z``)."""
        self.z = self.F @ self.z


def reference_frequency(reference: np.ndarray, dt: float, share: float = 0.5) -> float | None:
    """The frequency (Hz) that carries most of a reference's variation, when it carries at least
    ``share`` of it (with its two neighbouring bins); None for a reference without one (a step, a
    chirp, a constant).

    Parameters
    ----------
    reference : (p, K) the reference, one column per step
    dt : its sampling time (s)

    Returns
    -------
    float or None

    Examples
    --------
    >>> t = 0.01 * np.arange(1000)
    >>> reference_frequency(np.stack([np.sin(2 * np.pi * 1.5 * t), 2 * np.cos(2 * np.pi * 1.5 * t)]), 0.01)
    1.5
    >>> reference_frequency(np.ones((2, 1000)), 0.01) is None
    True
    """
    y = np.asarray(reference, float)
    y = y - y.mean(axis=1, keepdims=True)
    power = (np.abs(np.fft.rfft(y, axis=1)) ** 2).sum(axis=0)
    power[0] = 0.0
    total = power.sum()
    if y.shape[1] < 4 or total <= 0:
        return None
    peak = int(np.argmax(power))
    if power[max(peak - 1, 0):peak + 2].sum() < share * total:
        return None
    return float(np.fft.rfftfreq(y.shape[1], dt)[peak])


def joint_error_radius(rom, gain: np.ndarray, disturbance: OutputDisturbance) -> float:
    """Spectral radius of the joint error dynamics of a state observer ``gain`` (r, p) and ``disturbance``:
    ``[[A - L C, -L E], [-K C, F - K E]]``; below 1 the pair is a stable estimator.

    Returns
    -------
    float
    """
    a = np.block([[rom.A - gain @ rom.C, -gain @ disturbance.E],
                  [-disturbance.K @ rom.C, disturbance.F - disturbance.K @ disturbance.E]])
    return float(np.abs(np.linalg.eigvals(a)).max())


def joint_kalman_gains(rom, disturbance: OutputDisturbance, input_noise: float, disturbance_noise: float,
                       measurement_noise: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The steady-state Kalman predictor and filter of the ROM augmented by ``disturbance``'s model.

    Process noise enters the ROM through its inputs (covariance ``input_noise^2 B B^T``, in the
    inputs' units) and every disturbance state (``disturbance_noise^2 I``, outputs' units); the
    outputs carry ``measurement_noise^2 I``. Only the ratios of the three matter.

    Returns
    -------
    (L (r, p), K (p n, p), M (r + p n, p))
        The predictor's state and disturbance gains on the shared residual (``disturbance.K`` is
        set to K), and the filter's gain M: the estimate of ``[x_k; z_k]`` from outputs up to
        ``y_k`` is the prediction plus M times ``y_k``'s residual (``[L; K] = [[A, 0], [0, F]] M``).

    Examples
    --------
    >>> from eelrom.rom import LinearROM
    >>> rom = LinearROM(A=[[0.9]], B=[[1.0]], C=[[1.0]], D=[[0.0]], dt=0.01)
    >>> dist = OutputDisturbance(1, 0.5)
    >>> l, k, m = joint_kalman_gains(rom, dist, 0.1, 0.1, 1.0)
    >>> joint_error_radius(rom, l, dist) < 1
    True
    >>> bool(np.allclose(np.vstack([l, k]), np.diag([0.9, 1.0]) @ m))
    True
    """
    from scipy.linalg import solve_discrete_are

    r, nz = rom.r, disturbance.F.shape[0]
    a = np.block([[rom.A, np.zeros((r, nz))], [np.zeros((nz, r)), disturbance.F]])
    c = np.hstack([rom.C, disturbance.E])
    q = np.zeros((r + nz, r + nz))
    q[:r, :r] = input_noise ** 2 * rom.B @ rom.B.T + 1e-12 * input_noise ** 2 * np.eye(r)
    q[r:, r:] = disturbance_noise ** 2 * np.eye(nz)
    rr = measurement_noise ** 2 * np.eye(rom.p)
    try:
        p = solve_discrete_are(a.T, c.T, q, rr)
    except (np.linalg.LinAlgError, ValueError) as exc:
        raise InvalidArgument(f"the joint Kalman estimator does not exist for this ROM: {exc}") from None
    filter_gain = p @ c.T @ np.linalg.inv(c @ p @ c.T + rr)
    gain = a @ filter_gain
    disturbance.K = gain[r:]
    return gain[:r], gain[r:], filter_gain
