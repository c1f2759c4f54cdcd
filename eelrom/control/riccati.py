"""The MPC's unconstrained plan ``-H^-1 f`` by a Riccati recursion instead of a dense ``H^-1``.

The condensed QP ``min 1/2 w'Hw + f'w`` of :class:`~eelrom.control.mpc.MPC` is an LQ problem in
disguise: with the augmented state ``xi_i = (x_i, w_{i-1})`` (the ROM state and the previous
input channels, which the rate term needs), ``xi_{i+1} = Ah xi_i + Bh w_i`` with
``Ah = [[A, 0], [0, 0]]`` and ``Bh = [[B G], [I]]`` from ``xi_0 = 0``, and the stage costs are
quadratic in ``(xi_i, w_i)`` plus ``f_i' w_i``. The feedback part of the Riccati recursion
depends on H alone and is computed once (:class:`RiccatiPlan`); each solve then runs the affine
backward pass and a forward rollout, O(T (r + nw)^2) operations on per-stage matrices of
(2 (r + nw) + nw) nw numbers (0.5 MB at T = 499, r = 18, three channels), where a product with a
dense ``H^-1`` reads n^2 / 2 numbers (9 MB). Both give the same plan to rounding
(``tests/test_mpc.py``).
"""

from __future__ import annotations

import numpy as np
from numba import njit

from ..errors import NumericalFailure
from .kernels import LOOP_MATH, add_rows


@njit(cache=True, fastmath=LOOP_MATH)
def _affine_solve(gain, cross, rinv, a, at, bgt, f):
    """The plan ``w`` (N, nw) minimizing the LQ problem with input-only linear terms ``f`` (N, nw).

    gain, cross : (N, nw, nx) feedback ``K_i`` and ``Se_i``; rinv : (N, nw, nw) ``Re_i^-1``;
    a, at : (r, r) ``A`` and ``A'``; bgt : (nw, r) ``(B G)'``; nx = r + nw.
    """
    n_st, nw, nx = gain.shape
    r = a.shape[0]
    ff = np.empty((n_st, nw))  # the feedforward terms k_i
    p, pn, ge = np.zeros(nx), np.empty(nx), np.empty(nw)
    for i in range(n_st - 1, -1, -1):
        for c in range(nw):  # ge = f_i + Bh' p = f_i + (B G)' p_x + p_w
            s = f[i, c] + p[r + c]
            for j in range(r):
                s += bgt[c, j] * p[j]
            ge[c] = s
        for c in range(nw):
            s = 0.0
            for d in range(nw):
                s += rinv[i, c, d] * ge[d]
            ff[i, c] = s
        pn[:] = 0.0  # p <- Ah' p - Se_i' k_i
        add_rows(pn[:r], a, p[:r])
        for c in range(nw):
            kc = ff[i, c]
            for j in range(nx):
                pn[j] -= cross[i, c, j] * kc
        p[:] = pn
    w = np.empty((n_st, nw))
    xi, xn = np.zeros(nx), np.empty(nx)
    for i in range(n_st):
        for c in range(nw):  # w_i = -K_i xi_i - k_i
            s = -ff[i, c]
            for j in range(nx):
                s -= gain[i, c, j] * xi[j]
            w[i, c] = s
        xn[:] = 0.0  # xi <- Ah xi + Bh w_i
        add_rows(xn[:r], at, xi[:r])
        add_rows(xn[:r], bgt, w[i])
        xn[r:] = w[i]
        xi[:] = xn
    return w


class RiccatiPlan:
    """``-H^-1 f`` for the MPC's condensed Hessian, from the model instead of H.

    Parameters
    ----------
    a : (r, r) ROM ``A``
    bg, dg : (r, nw), (p, nw) ``B G`` and ``D G`` on the QP's input channels
    c : (p, r)
    w_y : (p,) output weights
    gtg : (nw, nw) ``G' G``
    input_weight, rate_weight : the MPC's ``c_u``, ``c_du``
    horizon : T
    has_d : the plan carries ``u_T`` (D != 0), N = T + 1 input blocks; else N = T

    Examples
    --------
    >>> from eelrom.control import MPC
    >>> from eelrom.rom import LinearROM
    >>> rom = LinearROM(A=[[0.9]], B=[[0.1, -0.1]], C=[[1.0]], D=np.zeros((1, 2)), dt=0.01)
    >>> mpc = MPC(rom, horizon=20, output_weights=1.0, input_weight=1e-4, rate_weight=1e-3, u_max=2.0)
    >>> lq = RiccatiPlan(rom.A, rom.B @ mpc.input_map, rom.C, rom.D @ mpc.input_map, mpc.w_y,
    ...                  mpc.input_map.T @ mpc.input_map, 1e-4, 1e-3, 20, False)
    >>> f = np.linspace(-1.0, 1.0, 20)
    >>> bool(np.allclose(lq.solve(f), -np.linalg.solve(mpc.H, f)))
    True
    """

    def __init__(self, a, bg, c, dg, w_y, gtg, input_weight: float, rate_weight: float, horizon: int,
                 has_d: bool):
        a, bg, c, dg = (np.ascontiguousarray(v, dtype=float) for v in (a, bg, c, dg))
        r, nw = bg.shape
        nx, n_st = r + nw, horizon + 1 if has_d else horizon
        ctwc, dtwc, dtwd = c.T @ (w_y[:, None] * c), dg.T @ (w_y[:, None] * c), dg.T @ (w_y[:, None] * dg)
        ah = np.zeros((nx, nx))
        ah[:r, :r] = a
        bh = np.vstack([bg, np.eye(nw)])
        p = np.zeros((nx, nx))
        if not has_d:  # y_T = C x_T is the terminal cost
            p[:r, :r] = 2 * ctwc
        self.gain, self.cross = np.empty((n_st, nw, nx)), np.empty((n_st, nw, nx))
        self.rinv = np.empty((n_st, nw, nw))
        for i in range(n_st - 1, -1, -1):
            qs, ss, rs = np.zeros((nx, nx)), np.zeros((nw, nx)), 2 * input_weight * gtg
            if 1 <= i <= horizon and (has_d or i < horizon):  # y_i = C x_i + D G w_i in the cost
                qs[:r, :r] += 2 * ctwc
                ss[:, :r] += 2 * dtwc
                rs = rs + 2 * dtwd
            if i < horizon:  # the rate w_i - w_{i-1}
                rate = 2 * rate_weight * gtg
                qs[r:, r:] += rate
                ss[:, r:] -= rate
                rs = rs + rate
            pb = p @ bh
            re = rs + bh.T @ pb
            se = ss + pb.T @ ah
            try:
                rinv = np.linalg.inv(np.linalg.cholesky(0.5 * (re + re.T)))
            except np.linalg.LinAlgError as exc:
                raise NumericalFailure("the MPC QP's Hessian is not positive definite") from exc
            rinv = rinv.T @ rinv
            k = rinv @ se
            p = qs + ah.T @ p @ ah - se.T @ k
            p = 0.5 * (p + p.T)
            self.gain[i], self.cross[i], self.rinv[i] = k, se, rinv
        self._a, self._at, self._bgt = a, np.ascontiguousarray(a.T), np.ascontiguousarray(bg.T)
        self.n_blocks, self.nw = n_st, nw

    def solve(self, f: np.ndarray) -> np.ndarray:
        """The unconstrained optimum ``-H^-1 f`` (n,) of the QP with linear term ``f`` (n,), n = N nw.

        Returns
        -------
        (n,) array
        """
        w = _affine_solve(self.gain, self.cross, self.rinv, self._a, self._at, self._bgt,
                          np.ascontiguousarray(f, dtype=float).reshape(self.n_blocks, self.nw))
        return w.ravel()
