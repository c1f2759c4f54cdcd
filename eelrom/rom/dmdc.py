"""Dynamic mode decomposition with control (Proctor, Brunton & Kutz 2016).

With snapshot pairs ``X -> X'`` and inputs ``U`` (pairs never cross trials),
``Omega = [X; U] ~ Ut S Vt^T`` (rank q) and ``X' ~ Uh Sh Vh^T`` (rank r):

    A = Uh^T X' Vt S^-1 Ut1^T Uh   (r x r),   B = Uh^T X' Vt S^-1 Ut2^T   (r x m)

and the output map ``C = Y X^+ Uh`` (p x r). Everything is computed from Gram
matrices of the snapshots (K x K), so nothing n x n, p x n or n x q is formed:
``Ut1^T Uh = S^-1 Vt^T X^T Uh`` and ``Uh = X' Vh Sh^-1``.
"""

from __future__ import annotations

import numpy as np

from .base import LinearROM, as_trial_list


def _eig_desc(g: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    w, v = np.linalg.eigh(0.5 * (g + g.T))
    order = np.argsort(w)[::-1]
    return np.sqrt(np.clip(w[order], 0, None)), v[:, order]


def fit_dmdc(states, inputs, outputs, *, r: int, q: int | None = None, rtol: float = 1e-7,
             dt: float = 0.01) -> LinearROM:
    """DMDc ROM of dimension ``r``.

    Parameters
    ----------
    states : (n, K) or list of (n, K_i), centered
    inputs : (m, K) or list of (m, K_i)
    outputs : (p, K) or list of (p, K_i), centered
    r : rank of the output space (ROM dimension)
    q : rank of the input space; default min(1000, number of pairs); clipped to the
        numerical rank of Omega (singular values above ``rtol * s_max``; singular
        values from a Gram matrix are accurate to about sqrt(machine eps) relative,
        so ``rtol`` should not go below ~1e-7)
    """
    xs, us, ys = (as_trial_list(a) for a in (states, inputs, outputs))
    x = np.hstack([a[:, :-1] for a in xs])
    xp = np.hstack([a[:, 1:] for a in xs])
    u = np.hstack([a[:, :-1] for a in us])
    y = np.hstack([a[:, :-1] for a in ys])
    n_pairs = x.shape[1]
    gxx = x.T @ x
    g_omega = gxx + u.T @ u
    s_o, v_o = _eig_desc(g_omega)
    rank_o = int((s_o > rtol * s_o[0]).sum())
    q_req = min(1000, n_pairs) if q is None else q
    q_used = min(q_req, rank_o)
    s_o, v_o = s_o[:q_used], v_o[:, :q_used]
    s_h, v_h = _eig_desc(xp.T @ xp)
    rank_h = int((s_h > rtol * s_h[0]).sum())
    if r > rank_h:
        raise ValueError(f"r = {r} exceeds the rank of the shifted snapshots ({rank_h})")
    s_h, v_h = s_h[:r], v_h[:, :r]
    uh = xp @ (v_h / s_h)  # (n, r) orthonormal
    xt_uh = x.T @ uh  # (K, r)
    xp_vt_sinv = (xp.T @ uh).T @ (v_o / s_o)  # Uh^T X' Vt S^-1  (r, q)
    ut1_uh = (v_o / s_o).T @ xt_uh  # Ut1^T Uh = S^-1 Vt^T X^T Uh  (q, r)
    ut2 = (u @ (v_o / s_o)).T  # Ut2^T (q, m)
    a = xp_vt_sinv @ ut1_uh
    b = xp_vt_sinv @ ut2
    # C = Y X^+ Uh with X^+ from the SVD of X (numerical rank)
    s_x, v_x = _eig_desc(gxx)
    kx = int((s_x > rtol * s_x[0]).sum())
    s_x, v_x = s_x[:kx], v_x[:, :kx]
    ux_uh = (v_x / s_x).T @ xt_uh  # U_x^T Uh (kx, r)
    c = (y @ (v_x / s_x)) @ ux_uh
    meta = {"q_requested": q_req, "q": q_used, "omega_rank": rank_o, "x_rank": kx,
            "singular_values": s_h.tolist()}
    return LinearROM(a, b, c, np.zeros((c.shape[0], b.shape[1])), dt, "dmdc", meta)

