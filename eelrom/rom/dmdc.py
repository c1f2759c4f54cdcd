"""Dynamic mode decomposition with control (Proctor, Brunton & Kutz 2016).

With snapshot pairs ``X -> X'`` and inputs ``U`` (pairs never cross trials),
``Omega = [X; U] ~ Ut S Vt^T`` (rank q) and ``X' ~ Uh Sh Vh^T`` (rank r):

    A = Uh^T X' Vt S^-1 Ut1^T Uh   (r x r),   B = Uh^T X' Vt S^-1 Ut2^T   (r x m)

and the output map ``C = Y X^+ Uh`` (p x r).

The fit runs on coordinates ``Z = Phi^T X`` (k x K) in an orthonormal basis
``Phi`` (n x k) of the snapshots: a streamed POD basis, the states themselves when
n is small, or an exact basis from :func:`pod_basis`. Every quantity above is an
inner product of snapshots, so the ROM does not depend on the basis as long as
it spans them. Trials are read one at a time and only k-sized cross products
are kept (``Omega Omega^T``, ``X' X'^T``, ``X' Omega^T``, ``Y X^T``): memory and
time grow with k, not with the number of snapshots, and nothing n x n, p x n or
K x K is formed. Since ``Omega = Ut S Vt^T``, ``X' Vt S^-1 = (X' Omega^T) Ut S^-2``,
and ``X^+ = X^T Ux Sx^-2 Ux^T``.

Positions alone are not a Markov state of a second-order system, so the snapshots
may be augmented (``snapshots``): ``velocity`` stacks ``[z; dz/dt]`` (8th-order
differences), ``delay`` stacks ``[z_k; z_{k-1}]`` (the first sample of each trial
is dropped); the ROM dimension r is still the rank kept of the augmented data.
"""

from __future__ import annotations

from typing import Literal

import numpy as np

from ..errors import InvalidArgument
from .base import LinearROM, as_trial_list, trial_arrays
from .basis import PODBasis, pod_basis
from .ddt import derivative
from .linalg import gram_eig, numerical_rank


def fit_dmdc(states, inputs, outputs, *, r: int, dt: float, q: int | None = None, rtol: float = 1e-7,
             basis: PODBasis | None = None,
             snapshots: Literal["positions", "velocity", "delay"] = "positions") -> LinearROM:
    """DMDc ROM of dimension ``r``.

    Parameters
    ----------
    states : (n, K) or list of (n, K_i) or of callables loading them, centered
    inputs : (m, K) or list of (m, K_i)
    outputs : (p, K) or list of (p, K_i), centered
    r : rank of the output space (ROM dimension)
    dt : sampling time (s), required as for the other fits
    q : rank of the input space; default min(1000, number of pairs); clipped to the
        numerical rank of Omega (singular values above ``rtol * s_max``; singular
        values from a Gram matrix are accurate to about sqrt(machine eps) relative,
        so ``rtol`` should not go below ~1e-7)
    basis : POD basis of the states; the fit runs on ``Phi^T X`` (exact when it spans them)
    snapshots : ``positions`` (the study's), ``velocity`` or ``delay`` augmentation

    Notes
    -----
    ``A`` and ``B`` divide by the ``q`` kept singular values of ``Omega``
    (``metadata['omega_singular_values']``), so data perturbations along the smallest
    are amplified by ``s_max / s_q``. The study's default keeps all of them down to
    ``rtol``; ``benchmarks/bench_dmdc_conditioning.py`` prints how far a round-off-size
    perturbation of the states moves the ROM at each q (docs/differences.md).

    Returns
    -------
    LinearROM
        ``metadata['omega_singular_values']``: the singular values of ``Omega`` the fit divided by.

    Examples
    --------
    >>> from eelrom.rom import LinearROM, zero_order_hold
    >>> k = 40.0 * np.array([[2.0, -1.0], [-1.0, 1.0]])  # two masses in a chain, the second one driven
    >>> ad, bd = zero_order_hold(np.block([[np.zeros((2, 2)), np.eye(2)], [-k, -0.05 * k]]), [[0], [0], [0], [1]], 0.01)
    >>> plant = LinearROM(ad, bd, np.eye(2, 4), np.zeros((2, 1)), dt=0.01)  # outputs: the positions
    >>> u = np.sin(2 * np.pi * 0.7 * np.arange(1000) * 0.01)[None, :]
    >>> q, x = plant.simulate(u, return_states=True)  # the full state (4, 1000) makes DMDc exact
    >>> rom = fit_dmdc(x, u, q, dt=0.01, r=4)
    >>> bool(np.allclose(rom.simulate(u), q, atol=1e-8))
    True
    """
    if snapshots not in ("positions", "velocity", "delay"):
        raise InvalidArgument(f"snapshots must be positions, velocity or delay, got {snapshots!r}")
    us, ys = (as_trial_list(a) for a in (inputs, outputs))
    if basis is None:
        states = [states] if isinstance(states, np.ndarray) else list(states)
        if next(trial_arrays(states[:1])).shape[0] > sum(u.shape[1] for u in us):
            # more DOF than snapshots: coordinates in an exact basis of the snapshots
            basis = pod_basis(trial_arrays(states), sum(u.shape[1] for u in us), max(u.shape[1] for u in us),
                              rtol=1e-12)
    phi = None if basis is None else np.linalg.qr(basis.vectors)[0]  # re-orthonormalize Gram-built vectors
    k = None
    for x, u, y in zip(trial_arrays(states), us, ys):
        z = x if phi is None else phi.T @ x
        proj_rank = z.shape[0]
        if snapshots == "velocity":
            z = np.vstack([z, derivative(z, dt, 1)])
        elif snapshots == "delay":
            z, u, y = np.vstack([z[:, 1:], z[:, :-1]]), u[:, 1:], y[:, 1:]
        if k is None:
            k, m = z.shape[0], u.shape[0]
            g_o, g_h, p_ho, y_x, n_pairs = (np.zeros((k + m, k + m)), np.zeros((k, k)), np.zeros((k, k + m)),
                                            np.zeros((y.shape[0], k)), 0)
        omega = np.vstack([z[:, :-1], u[:, :-1]])
        g_o += omega @ omega.T
        g_h += z[:, 1:] @ z[:, 1:].T
        p_ho += z[:, 1:] @ omega.T
        y_x += y[:, :-1] @ z[:, :-1].T
        n_pairs += z.shape[1] - 1
    s_o, ut = gram_eig(g_o, symmetrize=True)
    rank_o = numerical_rank(s_o, rtol)
    q_req = min(1000, n_pairs) if q is None else q
    q_used = min(q_req, rank_o)
    s_o, ut = s_o[:q_used], ut[:, :q_used]
    s_h, uh = gram_eig(g_h, symmetrize=True)
    rank_h = numerical_rank(s_h, rtol)
    if r > rank_h:
        raise InvalidArgument(f"r = {r} exceeds the rank of the shifted snapshots ({rank_h})")
    s_h, uh = s_h[:r], uh[:, :r]  # (k, r) orthonormal
    xp_vt_sinv = uh.T @ p_ho @ (ut / s_o**2)  # Uh^T X' Vt S^-1  (r, q)
    a = xp_vt_sinv @ (ut[:k].T @ uh)
    b = xp_vt_sinv @ ut[k:].T
    s_x, ux = gram_eig(g_o[:k, :k], symmetrize=True)  # X X^T
    kx = numerical_rank(s_x, rtol)
    s_x, ux = s_x[:kx], ux[:, :kx]
    c = y_x @ (ux / s_x**2) @ (ux.T @ uh)
    meta = {"projection_rank": proj_rank, "snapshots": snapshots, "q_requested": q_req, "q": q_used,
            "omega_rank": rank_o, "x_rank": kx, "singular_values": s_h.tolist(),
            "omega_singular_values": s_o.tolist()}
    return LinearROM(a, b, c, np.zeros((c.shape[0], b.shape[1])), dt, "dmdc", meta)
