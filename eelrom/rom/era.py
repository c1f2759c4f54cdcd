"""ERA (Juang & Pappa 1985) on Markov parameters from OKID (Juang, Phan, Horta & Longman 1993).

OKID fits an ARX (observer) model of order ``l`` by least squares,

    y_k = D u_k + sum_{i=1..l} (Mu_i u_{k-i} + My_i y_{k-i}),

pooling the rows of every trial (no window crosses a trial), and recovers the
system Markov parameters ``Y_0 = D``, ``Y_k = C A^{k-1} B`` by

    Y_k = Mu_k + sum_{i=1..min(k,l)} My_i Y_{k-i}       (Mu_k = 0 for k > l).

ERA then factors the Hankel matrices of ``Y_1 .. Y_{2 T_H}``. Inputs confined
to a subspace (the antagonistic pairs ``u_{2i+1} = -u_{2i}`` have rank 3) are
identified on an orthonormal basis ``W`` of their span and mapped back exactly:
``B = B_w W^T``, ``D = D_w W^T``. The paper's direct estimate ``Y U^+`` (one
trial, block-Toeplitz input matrix) is available as ``markov="direct"``.
"""

from __future__ import annotations

import numpy as np

from ..errors import InvalidArgument
from .base import LinearROM, as_trial_list, input_span
from .linalg import numerical_rank


#: singular values of the Hankel matrix above this fraction of the largest count toward its rank
HANKEL_RTOL = 1e-12
#: markov='auto' keeps the direct estimate while its realization's spectral radius is at most this
#: (1.001^499 = 1.6: harmless over the MPC's horizon)
STABLE_RADIUS = 1.001


def okid_markov(inputs: list[np.ndarray], outputs: list[np.ndarray], n_markov: int, order: int,
                ridge: float = 0.0) -> np.ndarray:
    """System Markov parameters (n_markov, p, m) from input-output data by OKID.

    Parameters
    ----------
    inputs : list of (m, K_i)
    outputs : list of (p, K_i)
    n_markov : how many parameters, ``Y_0 .. Y_{n_markov-1}``
    order : observer (ARX) order l
    ridge : optional Tikhonov weight on the ARX coefficients (relative to the data scale)

    Returns
    -------
    (n_markov, p, m) ndarray
    """
    m, p = inputs[0].shape[0], outputs[0].shape[0]
    rows_phi, rows_y = [], []
    for u, y in zip(inputs, outputs):
        k = u.shape[1]
        if k <= order:
            raise InvalidArgument(f"a trial of {k} samples is too short for observer order {order}")
        v = np.vstack([u, y])  # (m+p, K)
        cols = [u[:, order:]]
        for i in range(1, order + 1):
            cols.append(v[:, order - i: k - i])
        rows_phi.append(np.vstack(cols))  # (m + l(m+p), K-l)
        rows_y.append(y[:, order:])
    phi = np.hstack(rows_phi)
    yy = np.hstack(rows_y)
    g = phi @ phi.T
    if ridge > 0:
        g = g + ridge * np.trace(g) / g.shape[0] * np.eye(g.shape[0])
    coef = np.linalg.lstsq(g, phi @ yy.T, rcond=None)[0].T  # (p, m + l(m+p))
    d = coef[:, :m]
    mu = [coef[:, m + (i - 1) * (m + p): m + (i - 1) * (m + p) + m] for i in range(1, order + 1)]
    my = [coef[:, m + (i - 1) * (m + p) + m: m + i * (m + p)] for i in range(1, order + 1)]
    out = np.empty((n_markov, p, m))
    out[0] = d
    for k in range(1, n_markov):
        acc = mu[k - 1].copy() if k <= order else np.zeros((p, m))
        for i in range(1, min(k, order) + 1):
            acc += my[i - 1] @ out[k - i]
        out[k] = acc
    return out


def direct_markov(u: np.ndarray, y: np.ndarray, n_markov: int) -> np.ndarray:
    """The paper's estimate ``Y U^+`` with the block-Toeplitz input matrix (one trial).

    Returns
    -------
    (n_markov, p, m) ndarray
    """
    m, k = u.shape
    n = min(n_markov, k)
    toe = np.zeros((m * n, k))
    for i in range(n):
        toe[i * m:(i + 1) * m, i:] = u[:, : k - i]
    mk = y @ np.linalg.pinv(toe)  # (p, m n)
    out = np.zeros((n_markov, y.shape[0], m))
    out[:n] = mk.reshape(y.shape[0], n, m).transpose(1, 0, 2)
    return out


def _output_error(rom: LinearROM, inputs: list[np.ndarray], outputs: list[np.ndarray]) -> float:
    """Relative output error ``||Y - Y~||_F / ||Y||_F`` of the ROM's open-loop simulation over the trials."""
    num = sum(float(np.linalg.norm(y - rom.simulate(u)) ** 2) for u, y in zip(inputs, outputs))
    den = sum(float(np.linalg.norm(y) ** 2) for y in outputs)
    return float(np.sqrt(num / den)) if den > 0 else float("inf")


def choose_markov(inputs, outputs, *, r: int, dt: float, hankel_size: int | None = None, order: int | None = None,
                  ridge: float = 0.0, rtol: float = 1e-9) -> LinearROM:
    """``fit_era(markov='auto')``: fit the candidates (direct for one trial, OKID always), keep the one
    whose realization reproduces the training trials best, preferring realizations whose spectral
    radius is at most :data:`STABLE_RADIUS`.

    Returns
    -------
    LinearROM ; ``metadata['markov_evidence']`` holds each candidate's training error and radius
    """
    us, ys = as_trial_list(inputs), as_trial_list(outputs)
    candidates = {}
    if len(us) == 1:
        candidates["direct"] = fit_era(us, ys, r=r, dt=dt, hankel_size=hankel_size, markov="direct", rtol=rtol)
    candidates["okid"] = fit_era(us, ys, r=r, dt=dt, hankel_size=hankel_size, order=order, markov="okid",
                                 ridge=ridge, rtol=rtol)
    evidence = {name: {"training_error": _output_error(rom, us, ys),
                       "spectral_radius": float(np.abs(np.linalg.eigvals(rom.A)).max())}
                for name, rom in candidates.items()}
    stable = [n for n in candidates if evidence[n]["spectral_radius"] <= STABLE_RADIUS] or list(candidates)
    best = min(stable, key=lambda n: evidence[n]["training_error"])
    rom = candidates[best]
    rom.metadata.update({"markov_requested": "auto", "markov_evidence": evidence})
    return rom


def era(markov: np.ndarray, r: int, hankel_size: int, dt: float) -> LinearROM:
    """Eigensystem realization of order r from Markov parameters (N, p, m), ``N >= 2 T_H + 1``.

    Returns
    -------
    LinearROM
        (r states; A (r, r), B (r, m), C (p, r), D (p, m) = Y_0).
    """
    n, p, m = markov.shape
    th = hankel_size
    if n < 2 * th + 1:
        raise InvalidArgument(f"Hankel size {th} needs {2 * th + 1} Markov parameters, got {n}")
    h = np.empty((th * p, th * m))
    h2 = np.empty((th * p, th * m))
    for i in range(th):
        for j in range(th):
            h[i * p:(i + 1) * p, j * m:(j + 1) * m] = markov[1 + i + j]
            h2[i * p:(i + 1) * p, j * m:(j + 1) * m] = markov[2 + i + j]
    uu, s, vt = np.linalg.svd(h, full_matrices=False)
    rank = numerical_rank(s, HANKEL_RTOL)
    if r > rank:
        raise InvalidArgument(f"r = {r} exceeds the rank of the Hankel matrix ({rank})")
    ur, sr, vr = uu[:, :r], s[:r], vt[:r].T
    sq = np.sqrt(sr)
    a = (ur / sq).T @ h2 @ (vr / sq)
    b = (sq[:, None] * vr.T)[:, :m]
    c = (ur * sq)[:p]
    return LinearROM(a, b, c, markov[0], dt, "era", {"hankel_size": th, "hankel_singular_values": s[: r + 1].tolist()})


def fit_era(inputs, outputs, *, r: int, dt: float, hankel_size: int | None = None, order: int | None = None,
            markov: str = "auto", ridge: float = 0.0, rtol: float = 1e-9) -> LinearROM:
    """ERA/OKID ROM of dimension ``r`` from input-output data (one or several trials).

    Parameters
    ----------
    inputs : (m, K) or list of (m, K_i)
    outputs : (p, K) or list of (p, K_i), centered
    r : ROM dimension
    dt : sampling time
    hankel_size : T_H, default ``floor(K/2) - 1`` with K the shortest trial
    order : OKID observer order, default ``max(2 r, 10)`` clipped to the data
    markov : 'okid', 'direct' (the paper's ``Y U^+``, one trial only), or 'auto': by evidence
        (:func:`choose_markov`): each candidate's realization simulates the training trials and
        the one with the smaller output error is kept, a realization with spectral radius above
        :data:`STABLE_RADIUS` only when every candidate has one. On persistently exciting data
        OKID's realization is the system and wins; on the study's single-sinusoid trials neither
        estimate is the impulse response, and the error decides (docs/differences.md).

    Returns
    -------
    LinearROM with ``metadata['markov']`` the estimate used

    Examples
    --------
    >>> rng = np.random.default_rng(0)
    >>> true = LinearROM(np.diag([0.9, 0.5]), rng.standard_normal((2, 1)), rng.standard_normal((3, 2)),
    ...                  np.zeros((3, 1)), 0.01)
    >>> u = rng.standard_normal((1, 400))
    >>> rom = fit_era(u, true.simulate(u), r=2, dt=0.01)
    >>> bool(np.allclose(rom.simulate(u), true.simulate(u), atol=1e-8))
    True
    """
    if markov == "auto":
        return choose_markov(inputs, outputs, r=r, dt=dt, hankel_size=hankel_size, order=order, ridge=ridge,
                             rtol=rtol)
    if markov not in ("okid", "direct"):
        raise InvalidArgument(f"markov must be auto, okid or direct, got {markov!r}")
    us, ys = as_trial_list(inputs), as_trial_list(outputs)
    w = input_span(us, rtol)  # (m, k)
    uw = [w.T @ u for u in us]
    kmin = min(u.shape[1] for u in us)
    th = kmin // 2 - 1 if hankel_size is None else hankel_size
    if th < 1:
        raise InvalidArgument("the trials are too short for a Hankel matrix")
    if r > th * min(w.shape[1], ys[0].shape[0]):
        raise InvalidArgument(f"r = {r} exceeds what a Hankel size of {th} can realize")
    n_markov = 2 * th + 1
    if markov == "direct":
        if len(us) != 1:
            raise InvalidArgument("the direct Markov estimate uses one trial; use markov='okid' to pool trials")
        mk = direct_markov(uw[0], ys[0], n_markov)
        order_used = None
    else:
        order_used = order if order is not None else max(2 * r, 10)
        mk = okid_markov(uw, ys, n_markov, order_used, ridge)
    rom = era(mk, r, th, dt)
    rom.B = rom.B @ w.T
    rom.D = rom.D @ w.T
    rom.metadata.update({"markov": markov, "observer_order": order_used, "input_rank": int(w.shape[1]),
                         "trials": len(us)})
    return rom
