"""Observer gains for a ROM: pole placement (Luenberger) and the steady-state Kalman gain.

Both give ``L`` (r, p) for the predictor-form observer
``x_{k+1} = A x_k + B u_k + L (y_k - C x_k - D u_k)``, whose error obeys
``e_{k+1} = (A - L C) e_k``.
"""

from __future__ import annotations

import hashlib

import numpy as np
from scipy.linalg import solve_discrete_are
from scipy.signal import place_poles

from ..errors import InvalidArgument, NumericalFailure
from ..rom.base import LinearROM
from ..rom.linalg import numerical_rank


def default_poles(r: int, low: float = -0.5, high: float = 0.5) -> np.ndarray:
    """The study's choice: r real poles evenly spaced in [low, high].

    Returns
    -------
    (r,) array

    Examples
    --------
    >>> default_poles(3)
    array([-0.5,  0. ,  0.5])
    """
    return np.linspace(low, high, r) if r > 1 else np.array([0.5 * (low + high)])


def luenberger_gain(rom: LinearROM, poles=None, tol: float = 1e-6) -> np.ndarray:
    """Gain ``L`` (r, p) with ``eig(A - L C) = poles`` (default: :func:`default_poles`).

    Works for any number of outputs: the poles are placed on (A^T, V) with V an
    orthonormal basis of C's row space (``C = U_k S_k V_k^T``), and
    ``L = L_k U_k^T``, so ``L C = L_k S_k V_k^T``.

    A process remembers the gains it placed (the last :data:`REMEMBERED_GAINS`), keyed by
    the exact bytes of A, C, the poles and ``tol``: YT's robustness iteration takes seconds
    for a 36-state ROM, and a plan's closed loops and estimates use each ROM many times.
    A remembered gain is returned as a copy, equal to the first to the last bit.

    Raises
    ------
    InvalidArgument
        If the number of poles is not the ROM's dimension.
    NumericalFailure
        If the poles cannot be placed (unobservable modes, or a pole repeated more
        often than the rank of C).

    Returns
    -------
    (r, p) array

    Examples
    --------
    >>> from eelrom.rom import LinearROM
    >>> rom = LinearROM(A=np.diag([0.9, 0.8]), B=[[1.0], [1.0]], C=[[1.0, 1.0]], D=[[0.0]], dt=0.01)
    >>> gain = luenberger_gain(rom, [0.1, 0.2])
    >>> sorted(np.linalg.eigvals(rom.A - gain @ rom.C).real.round(12).tolist())
    [0.1, 0.2]
    """
    a, c = np.ascontiguousarray(rom.A, float), np.ascontiguousarray(rom.C, float)
    r = a.shape[0]
    poles = default_poles(r) if poles is None else np.asarray(poles)
    if len(poles) != r:
        raise InvalidArgument(f"{len(poles)} poles given for a ROM of dimension {r}")
    key = hashlib.blake2b(repr((a.shape, c.shape, poles.dtype.str, float(tol))).encode()
                          + a.tobytes() + c.tobytes() + np.ascontiguousarray(poles).tobytes()).digest()
    if key not in _GAINS:
        while _GAINS and len(_GAINS) >= REMEMBERED_GAINS:
            del _GAINS[next(iter(_GAINS))]  # the oldest
        _GAINS[key] = _place_observer_poles(a, c, poles, tol)
    return _GAINS[key].copy()


#: how many observer gains a process remembers (:func:`luenberger_gain`)
REMEMBERED_GAINS = 64
_GAINS: dict[bytes, np.ndarray] = {}


def _place_observer_poles(a: np.ndarray, c: np.ndarray, poles: np.ndarray, tol: float) -> np.ndarray:
    """:func:`luenberger_gain`'s placement, (r, p), without the memory."""
    u, s, vt = np.linalg.svd(c, full_matrices=False)
    k = numerical_rank(s, 1e-10)
    if k == 0:
        raise NumericalFailure("the observer poles cannot be placed: the ROM's C is zero")
    ck = s[:k, None] * vt[:k]  # (k, r) = U_k^T C
    candidates = []
    try:
        import warnings

        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # YT's robustness iteration may not converge; we check below
            res = place_poles(a.T, ck.T, poles, method="YT" if k > 1 else "KNV0")
        candidates.append(res.gain_matrix.T)
    except ValueError:
        pass
    candidates += [_eigenstructure_gain(a, ck, poles, seed) for seed in range(8)]
    best, err = None, np.inf
    for lk in candidates:
        if lk is None:
            continue
        e = _placement_error(a - lk @ ck, poles)
        if e < err:
            best, err = lk, e
        if err <= tol:
            break
    if best is None or err > tol:
        raise NumericalFailure(f"the observer poles cannot be placed (missed by {err:.2e}): (A, C) has "
                          f"unobservable modes or C has rank {k} < the multiplicity of a pole")
    return best @ u[:, :k].T


def _placement_error(closed: np.ndarray, poles: np.ndarray) -> float:
    ev = np.linalg.eigvals(closed)
    return float(max(np.abs(np.sort(ev.real) - np.sort(poles.real)).max(), np.abs(ev.imag).max()))


def _eigenstructure_gain(a: np.ndarray, ck: np.ndarray, poles: np.ndarray, seed: int) -> np.ndarray | None:
    """Parametric eigenstructure assignment for the dual pair (A^T, C^T).

    For each pole choose ``w_i`` (random, seeded) and ``v_i = (A^T - p_i I)^{-1} C^T w_i``;
    then ``G = W V^{-1}`` gives ``(A^T - C^T G) v_i = p_i v_i``, and ``L = G^T`` (r, k).
    Robust where A's eigenvalues crowd near 1 and the poles are far (slow ROMs, fast observers).
    """
    r, k = a.shape[0], ck.shape[0]
    w = np.random.default_rng(seed).standard_normal((k, r))
    v = np.empty((r, r))
    for i, p in enumerate(poles.real):
        try:
            v[:, i] = np.linalg.solve(a.T - p * np.eye(r), ck.T @ w[:, i])
        except np.linalg.LinAlgError:
            return None
    scale = np.linalg.norm(v, axis=0)
    v, w = v / scale, w / scale  # (A^T - p I) v = C^T w keeps holding
    try:
        g_t = np.linalg.solve(v.T, w.T)  # V^T G^T = W^T
    except np.linalg.LinAlgError:
        return None
    return g_t  # L = G^T


def kalman_gain(rom: LinearROM, process_noise, measurement_noise) -> np.ndarray:
    """Steady-state predictor-form Kalman gain ``L = A P C^T (C P C^T + R)^{-1}``.

    Parameters
    ----------
    process_noise : (r, r) covariance Q, or a scalar times the identity
    measurement_noise : (p, p) covariance R, or a scalar times the identity

    Returns
    -------
    (r, p) array
        ``A - L C`` is stable for a detectable ROM.

    Examples
    --------
    >>> from eelrom.rom import LinearROM
    >>> rom = LinearROM(A=np.diag([0.9, 0.8]), B=[[1.0], [1.0]], C=[[1.0, 1.0]], D=[[0.0]], dt=0.01)
    >>> gain = kalman_gain(rom, process_noise=1e-2, measurement_noise=1.0)
    >>> bool(np.abs(np.linalg.eigvals(rom.A - gain @ rom.C)).max() < 1)
    True
    """
    a, c = rom.A, rom.C
    q = np.asarray(process_noise, float)
    r_ = np.asarray(measurement_noise, float)
    q = q * np.eye(a.shape[0]) if q.ndim == 0 else q
    r_ = r_ * np.eye(c.shape[0]) if r_.ndim == 0 else r_
    try:
        p = solve_discrete_are(a.T, c.T, q, r_)
    except (np.linalg.LinAlgError, ValueError) as exc:
        raise NumericalFailure(f"the Kalman gain does not exist for this ROM: {exc}") from None
    return a @ p @ c.T @ np.linalg.inv(c @ p @ c.T + r_)
