"""Lagrangian operator inference (Sharma et al.) with symmetric positive definite operators.

Model ``q'' + D q' + K q = B u``, ``y = C q`` on POD coordinates ``q = V^T x``
(``r/2`` basis vectors; the ROM state is ``[q; q']`` of dimension r). The
operators solve

    min ||Q'' + D Q' + K Q - B U||_F   s.t.  K = K^T >= eps I,  D = D^T >= eps I,

a convex problem whose data enter only through the Gram matrix of
``Z = [Q; Q'; U]`` and ``Q'' Z^T``. It is solved by accelerated projected
least squares: if the unconstrained solution is already feasible it is optimal;
otherwise ADMM (with residual balancing) on block-scaled variables, projecting K
and D onto {S = S^T >= eps I} by eigenvalue clipping. The answer is feasible by
construction and the stopping test is the relative size of a projected-gradient
step, which is zero exactly at the optimum (recorded as ``optimality_residual``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..errors import InvalidArgument
from .base import LinearROM, as_trial_list, trial_arrays, zero_order_hold
from .basis import PODBasis, pod_basis
from .ddt import derivative


@dataclass
class SPDFit:
    """Result of :func:`fit_second_order`."""

    K: np.ndarray
    D: np.ndarray
    B: np.ndarray
    iterations: int
    optimality_residual: float
    objective: float


def _project_spd(s: np.ndarray, eps: float) -> np.ndarray:
    s = 0.5 * (s + s.T)
    w, v = np.linalg.eigh(s)
    return (v * np.maximum(w, eps)) @ v.T


def fit_second_order(q: np.ndarray, qd: np.ndarray, qdd: np.ndarray, u: np.ndarray, *, eps: float = 1e-8,
                     tol: float = 1e-10, max_iterations: int = 20_000, constrained: bool = True) -> SPDFit:
    """Fit ``qdd + D qd + K q = B u`` in least squares with K, D SPD (eigenvalues >= eps).

    Parameters
    ----------
    q, qd, qdd : (k, N) reduced coordinates and their time derivatives
    u : (m, N) inputs
    eps : eigenvalue floor of K and D (in the units of the data)
    tol : stop when the projected-gradient step is below ``tol`` relative to the variables
    constrained : False gives the plain least-squares fit (for comparison)

    Returns
    -------
    SPDFit
        K, D (k, k), B (k, m), and the fit's iterations and residual.
    """
    k = q.shape[0]
    # block scaling keeps the constraint set (positive scalars) and conditions the problem
    sq, sv, su = (max(np.sqrt(np.mean(a**2)), 1e-300) for a in (q, qd, u))
    z = np.vstack([q / sq, qd / sv, u / su])
    g = z @ z.T
    c = qdd @ z.T  # (k, 2k+m)
    if not constrained:
        theta = -np.linalg.lstsq(g, c.T, rcond=None)[0].T
        return _unscale(theta, k, sq, sv, su, 0, 0.0, float(np.sum((theta @ z + qdd) ** 2)))

    eps_k, eps_d = eps * sq, eps * sv  # floors in scaled units (K' = K sq, D' = D sv)

    def project(t):
        t = t.copy()
        t[:, :k] = _project_spd(t[:, :k], eps_k)
        t[:, k:2 * k] = _project_spd(t[:, k:2 * k], eps_d)
        return t

    def objective(t):
        return float(np.trace(t @ g @ t.T) + 2 * np.sum(t * c)) + float(np.sum(qdd**2))

    def optimality(t):
        """Relative projected-gradient step: zero exactly at the constrained optimum."""
        step = 1.0 / (2 * np.linalg.eigvalsh(g)[-1])
        pg = t - project(t - step * 2 * (t @ g + c))
        return float(np.linalg.norm(pg) / max(np.linalg.norm(t), 1e-300))

    theta = -np.linalg.lstsq(g, c.T, rcond=None)[0].T
    if _is_feasible(theta, k, eps_k, eps_d):  # a symmetric SPD least-squares fit is already optimal
        return _unscale(theta, k, sq, sv, su, 0, optimality(theta), objective(theta))
    # ADMM on  f(theta) + indicator(W in SPD x SPD x R), theta = W, with residual balancing
    ev = np.linalg.eigvalsh(g)
    rho = 2 * np.sqrt(max(ev[0], ev[-1] * 1e-12) * ev[-1])
    w, lam = project(theta), np.zeros_like(theta)
    eye = np.eye(g.shape[0])
    inv = np.linalg.inv(2 * g + rho * eye)
    it, res = 0, np.inf
    for it in range(1, max_iterations + 1):
        theta = (rho * (w - lam) - 2 * c) @ inv
        w_old = w
        w = project(theta + lam)
        lam = lam + theta - w
        r_p = np.linalg.norm(theta - w)
        r_d = rho * np.linalg.norm(w - w_old)
        scale = max(np.linalg.norm(w), 1e-300)
        if r_p < tol * scale and r_d < tol * max(rho * np.linalg.norm(lam), 1e-300) or r_p + r_d < 1e-3 * tol * scale:
            res = optimality(w)
            if res < tol:
                break
        if it % 50 == 0:  # residual balancing (Boyd et al. 2011, 3.4.1)
            if r_p > 10 * r_d:
                rho, lam = rho * 2, lam / 2
                inv = np.linalg.inv(2 * g + rho * eye)
            elif r_d > 10 * r_p:
                rho, lam = rho / 2, lam * 2
                inv = np.linalg.inv(2 * g + rho * eye)
    res = optimality(w)
    return _unscale(w, k, sq, sv, su, it, res, objective(w))


def _is_feasible(theta, k, eps_k, eps_d) -> bool:
    kk, dd = theta[:, :k], theta[:, k:2 * k]
    sym = np.allclose(kk, kk.T, atol=1e-12 * np.abs(kk).max()) and np.allclose(dd, dd.T, atol=1e-12 * np.abs(dd).max())
    return bool(sym and np.linalg.eigvalsh(0.5 * (kk + kk.T)).min() >= eps_k
                and np.linalg.eigvalsh(0.5 * (dd + dd.T)).min() >= eps_d)


def _unscale(theta, k, sq, sv, su, it, res, objective) -> SPDFit:
    kk = theta[:, :k] / sq
    dd = theta[:, k:2 * k] / sv
    bb = -theta[:, 2 * k:] / su
    return SPDFit(K=0.5 * (kk + kk.T), D=0.5 * (dd + dd.T), B=bb, iterations=it, optimality_residual=res,
                  objective=objective)


def second_order_rom(fit: SPDFit, c_hat: np.ndarray, dt: float, metadata: dict | None = None) -> LinearROM:
    """Discrete first-order ROM of ``q'' + D q' + K q = B u``, ``y = C q``, by zero-order hold.

    Returns
    -------
    LinearROM
        2k states ``[q; q']``.
    """
    k, m = fit.B.shape
    ac = np.block([[np.zeros((k, k)), np.eye(k)], [-fit.K, -fit.D]])
    bc = np.vstack([np.zeros((k, m)), fit.B])  # +B (the paper prints -B)
    ad, bd = zero_order_hold(ac, bc, dt)
    c = np.hstack([c_hat, np.zeros((c_hat.shape[0], k))])
    return LinearROM(ad, bd, c, np.zeros((c.shape[0], m)), dt, "lopinf", metadata or {})


def check_dimension(r: int) -> None:
    """LOpInf's state is ``[q; q']`` on r/2 POD coordinates: r must be even and at least 2.

    Raises
    ------
    InvalidArgument
        For any other r.
    """
    if r < 2 or r % 2:
        raise InvalidArgument(f"LOpInf needs an even r >= 2 (state [q; q']), got r = {r}")


def fit_lopinf(states, inputs, outputs, *, dt: float, r: int, basis: PODBasis | None = None,
               eps: float = 1e-8, tol: float = 1e-10, max_iterations: int = 20_000,
               per_trial_rank: int = 200) -> LinearROM:
    """LOpInf ROM of state dimension ``r`` (``r/2`` POD vectors, state ``[q; q']``).

    Parameters
    ----------
    states : (n, K) or list of (n, K_i) or of callables loading them, centered; with a
        ``basis`` each trial is loaded once and projected (one trial in memory)
    inputs : (m, K) or list of (m, K_i)
    outputs : (p, K) or list of (p, K_i), centered
    dt : sampling time
    r : even ROM dimension
    basis : a precomputed POD basis of the same states (shared across a sweep)

    Returns
    -------
    LinearROM
        Discrete-time (zero-order hold of the fitted second-order model); ``metadata`` holds the
        basis size, the operators' eigenvalue bounds and the solver's residuals.

    Examples
    --------
    >>> from eelrom.rom import LinearROM, zero_order_hold
    >>> k = 40.0 * np.array([[2.0, -1.0], [-1.0, 1.0]])  # two masses in a chain, the second one driven
    >>> ad, bd = zero_order_hold(np.block([[np.zeros((2, 2)), np.eye(2)], [-k, -0.05 * k]]), [[0], [0], [0], [1]], 0.01)
    >>> plant = LinearROM(ad, bd, np.eye(2, 4), np.zeros((2, 1)), dt=0.01)  # outputs: the positions
    >>> u = np.sin(2 * np.pi * 0.7 * np.arange(1000) * 0.01)[None, :]
    >>> q = plant.simulate(u)  # positions (2, 1000): LOpInf fits the second-order model from them
    >>> rom = fit_lopinf(q, u, q, dt=0.01, r=4)
    >>> bool(np.abs(rom.simulate(u) - q).max() < 0.05 * np.abs(q).max())
    True
    """
    us, ys = (as_trial_list(a) for a in (inputs, outputs))
    check_dimension(r)
    k = r // 2
    if basis is None:
        states = list(states) if not isinstance(states, np.ndarray) else states
        basis = pod_basis(trial_arrays(states), k, per_trial_rank)
    if basis.vectors.shape[1] < k:
        raise InvalidArgument(f"r = {r} needs {k} POD vectors but the data has rank {basis.vectors.shape[1]}")
    v = basis.truncate(k)
    qs = [v.T @ x for x in trial_arrays(states)]
    q = np.hstack(qs)
    qd = np.hstack([derivative(a, dt, 1) for a in qs])
    qdd = np.hstack([derivative(a, dt, 2) for a in qs])
    u = np.hstack(us)
    fit = fit_second_order(q, qd, qdd, u, eps=eps, tol=tol, max_iterations=max_iterations)
    y = np.hstack(ys)
    c_hat = np.linalg.lstsq(q.T, y.T, rcond=None)[0].T
    meta = {"basis_vectors": k, "optimality_residual": fit.optimality_residual, "iterations": fit.iterations,
            "objective": fit.objective, "eps": eps, "tol": tol,
            "singular_values": basis.values[: k + 1].tolist()}
    return second_order_rom(fit, c_hat, dt, meta)

