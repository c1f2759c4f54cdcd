"""Reduced-order MPC: a dense box-constrained QP, built once and solved every step.

At step k, with estimate ``x_0 = x^_k`` and the previous input ``u_{-1}``, choose
``u_0 .. u_{T-1}`` (and ``u_T`` when D != 0, which only enters ``y_T``) to minimize::

    sum_{i=1..T} |C x_i + D u_i - y*_i|^2_Wy + sum_{i=0..T-1} (|u_i|^2_Wu + |u_i - u_{i-1}|^2_Wdu)
        [+ |u_T|^2_Wu when D != 0]

subject to ``x_{i+1} = A x_i + B u_i``, ``u_min <= u_i <= u_max`` (``u_min = -u_max``
unless an input has its own floor) and ``u = G w`` (the
antagonistic pairs, ``u_b = -u_a``: ``w`` holds the independent channels, three for
the eel). States are eliminated ("condensed"), leaving ``min 1/2 w'Hw + f'w``
with box bounds. ``H`` is assembled from the Markov parameters in O(T^2 p n_w^2)
without forming the (pT x n_w T) prediction matrix; per step only ``f`` changes::

    f = 2 [Fx x_0 - Gamma' Q y* - S' Rd e w_prev],

and ``Gamma' Q y*`` is a backward (adjoint) recursion in the r-dimensional state
space; so is every product ``H v`` the solver needs (:meth:`MPC.hessian_product`),
which then reads H only for the blocks it factors, and the unconstrained optimum
``-H^-1 f`` is a Riccati recursion (``riccati.RiccatiPlan``). The box QP is solved by the
warm-started active-set method of ``boxqp.BoxQP`` (DAQP as its fallback),
starting from the previous step's active bounds shifted by one block; a QP of at most
``MPC.DAQP_MAX_VARIABLES`` variables goes to DAQP first, the active-set method its fallback.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np
from numba import njit

from ..errors import InvalidArgument, NumericalFailure, QPFailed
from ..rom.base import LinearROM
from .boxqp import BoxQP
from .kernels import LOOP_MATH, add_rows
from .riccati import RiccatiPlan


def l2_cache_bytes(default: int = 2 ** 21) -> int:
    """One core's L2 cache size in bytes, from Linux's sysfs; ``default`` where it cannot be read.

    Returns
    -------
    int
    """
    try:
        text = open("/sys/devices/system/cpu/cpu0/cache/index2/size").read().strip().upper()
        return int(text[:-1]) * {"K": 2 ** 10, "M": 2 ** 20}[text[-1]] if text[-1] in "KM" else int(text)
    except (OSError, ValueError, IndexError, KeyError):
        return default


def antagonistic_map(m: int, pairs=None) -> np.ndarray:
    """``G`` (m, m - k) with ``u = G w``: a column ``e_a - e_b`` for each of the ``k`` antagonistic
    ``pairs`` (a, b), then ``e_i`` for each unpaired input. ``pairs`` None: (0, 1), (2, 3), ...

    Returns
    -------
    (m, m - k) float

    Examples
    --------
    >>> antagonistic_map(4)
    array([[ 1.,  0.],
           [-1.,  0.],
           [ 0.,  1.],
           [ 0., -1.]])
    """
    if pairs is None:
        if m % 2:
            raise InvalidArgument(f"antagonistic inputs come in pairs; the ROM has {m} inputs")
        pairs = np.arange(m).reshape(-1, 2)
    pairs = np.asarray(pairs, int).reshape(-1, 2)
    if pairs.size and (pairs.max() >= m or len(np.unique(pairs)) != pairs.size):
        raise InvalidArgument(f"antagonistic pairs {pairs.tolist()} must be distinct inputs of the ROM's {m}")
    free = [i for i in range(m) if i not in set(pairs.ravel().tolist())]
    t = np.zeros((m, len(pairs) + len(free)))
    for j, (a, b) in enumerate(pairs):
        t[a, j], t[b, j] = 1.0, -1.0
    for j, i in enumerate(free):
        t[i, len(pairs) + j] = 1.0
    return t


@njit(cache=True, fastmath=LOOP_MATH)
def _adjoint(a: np.ndarray, z: np.ndarray) -> np.ndarray:
    """``lam_n = z_n + A^T lam_{n+1}`` backward over columns n = T-1..0 of z (r, T); returns lam (r, T)."""
    r, t = z.shape
    lam = np.empty((t, r))
    cur, nxt = np.zeros(r), np.empty(r)
    for n in range(t - 1, -1, -1):
        nxt[:] = z[:, n]
        add_rows(nxt, a, cur)
        cur[:] = nxt
        lam[n] = cur
    return lam.T


@njit(cache=True, fastmath=LOOP_MATH)
def _forced_states(at: np.ndarray, bg: np.ndarray, w: np.ndarray, t: int) -> np.ndarray:
    """``x_i`` (r, t) for i = 1..t of ``x_{i+1} = A x_i + (B G) w_i`` from ``x_0 = 0``; w (>= t, nw),
    at (r, r) ``A'``, bg (nw, r) ``(B G)'``."""
    r = at.shape[0]
    xs = np.empty((t, r))
    x, nxt = np.zeros(r), np.empty(r)
    for i in range(t):
        nxt[:] = 0.0
        add_rows(nxt, at, x)
        add_rows(nxt, bg, w[i])
        x[:] = nxt
        xs[i] = x
    return xs.T


def input_lower_bounds(m: int, u_min, u_max: float) -> np.ndarray:
    """Each input's lower bound (m,): ``u_min`` (scalar or (m,); None: ``-u_max``), never below ``-u_max``.

    Returns
    -------
    (m,) float
    """
    low = np.full(m, -u_max) if u_min is None else np.maximum(np.broadcast_to(np.asarray(u_min, float), (m,)), -u_max)
    if (low >= u_max).any():
        raise InvalidArgument(f"an input's lower bound {low.max():.4g} is not below u_max = {u_max:.4g}")
    return low


def channel_lower_bounds(g: np.ndarray, u_low: np.ndarray, u_max: float) -> np.ndarray:
    """The lower bound of each QP channel ``w`` (nw,) of ``u = G w`` (``g`` (m, nw)): a channel that is
    one input keeps that input's bound ``u_low`` (m,); an antagonistic pair's is ``-u_max``.

    Returns
    -------
    (nw,) float
    """
    single = np.abs(g).sum(axis=0) == 1
    return np.where(single, (np.abs(g) * u_low[:, None]).sum(axis=0), -u_max)


def channel_markov_parameters(a: np.ndarray, bg: np.ndarray, c: np.ndarray, dg: np.ndarray,
                              horizon: int) -> np.ndarray:
    """Markov parameters in the QP's channels: ``M_0 = D G``, ``M_s = C A^{s-1} B G``, s = 1..T.

    Parameters
    ----------
    a : (r, r)
    bg : (r, nw) ``B G``
    c : (p, r)
    dg : (p, nw) ``D G``
    horizon : T

    Returns
    -------
    (T + 1, p, nw) float
    """
    mk = np.empty((horizon + 1,) + dg.shape)
    mk[0] = dg
    ab = bg.copy()
    for s in range(1, horizon + 1):
        mk[s] = c @ ab
        ab = a @ ab
    return mk


def output_hessian(markov: np.ndarray, w_y: np.ndarray, horizon: int, n_blocks: int) -> np.ndarray:
    """The tracking term's Hessian ``Gamma^T W Gamma`` (n, n), n = n_blocks nw, from the Markov
    parameters (T + 1, p, nw) without forming the prediction matrix Gamma (pT, n).

    Block (j, l), j <= l, is ``P_{l-j}(T - l)`` with ``P_d(n) = sum_{s <= n} M_{s+d}^T W M_s``: a
    cumulative sum per block diagonal d, O(T^2 p nw^2) in all. Output y_0 is not in the cost.

    Returns
    -------
    (n, n) float, symmetric
    """
    nw = markov.shape[2]
    hy = np.zeros((n_blocks, nw, n_blocks, nw))
    wm = w_y[None, :, None] * markov  # W M_s
    for d in range(n_blocks):
        count = horizon - d + 1
        if count <= 0:
            break
        cum = np.cumsum(np.einsum("spa,spb->sab", markov[d:d + count], wm[:count]), axis=0)
        cols = np.arange(d, n_blocks)
        ns = horizon - cols
        keep = ns >= 0
        cols, ns = cols[keep], ns[keep]
        blocks = cum[ns]  # (len, nw, nw) = H_y[l - d, l]
        hy[cols - d, :, cols, :] = blocks
        if d > 0:
            hy[cols, :, cols - d, :] = np.swapaxes(blocks, 1, 2)
    hy[0, :, 0, :] -= markov[0].T @ (w_y[:, None] * markov[0])  # y_0 is not in the cost
    return hy.reshape(n_blocks * nw, n_blocks * nw)


def input_hessian(gtg: np.ndarray, n_blocks: int, input_weight: float) -> np.ndarray:
    """The input term's Hessian ``R_u`` (n, n) on the channels (``gtg = G^T G`` (nw, nw)); with
    D != 0 it includes the last block ``u_T``, which keeps H definite.

    Returns
    -------
    (n, n) float
    """
    return np.kron(np.eye(n_blocks), input_weight * gtg)


def rate_hessian(gtg: np.ndarray, n_blocks: int, rate_weight: float, has_d: bool) -> np.ndarray:
    """The rate term's Hessian ``S^T R_du S`` (n, n), S the differences of consecutive input
    blocks; with D != 0 the last block ``u_T`` has no rate term.

    Returns
    -------
    (n, n) float
    """
    s = np.eye(n_blocks) - np.eye(n_blocks, k=-1)
    if has_d:
        s[-1, :] = 0.0
    return np.kron(s.T @ s, rate_weight * gtg)


@dataclass
class MPCStats:
    """Per-controller counters."""

    solves: int = 0
    failures: int = 0
    seconds: list = field(default_factory=list)


class MPC:
    """Linear MPC on a ROM with the objective and constraints above.

    Parameters
    ----------
    rom : LinearROM
    horizon : T
    output_weights : (p,) diagonal of W_y
    input_weight : scalar c_u (W_u = c_u I on the m inputs)
    rate_weight : scalar c_du (W_du = c_du I)
    u_max : bound on ``|u_i|_inf``
    antagonistic : optimize only the independent channels of the antagonistic ``input_pairs``
    input_pairs : (k, 2) antagonistic pairs (a, b), ``u_b = -u_a``; None: (0, 1), (2, 3), ...
    u_min : (m,) lowest value of each input (``-inf``: ``-u_max``); an input in a pair takes ``-u_max``

    Examples
    --------
    >>> from eelrom.rom import LinearROM
    >>> rom = LinearROM(A=[[0.9]], B=[[0.1, -0.1]], C=[[1.0]], D=np.zeros((1, 2)), dt=0.01)  # one antagonistic pair
    >>> mpc = MPC(rom, horizon=20, output_weights=1.0, input_weight=1e-4, rate_weight=0.0, u_max=2.0)
    >>> x0, yref, u_prev = np.zeros(1), np.ones((1, 20)), np.zeros(2)
    >>> plan = mpc.solve(x0, yref, u_prev)  # (m, T): a step of 1 needs the bound at first
    >>> plan[:, :2]
    array([[ 2.,  2.],
           [-2., -2.]])
    """

    #: above this size of H the QP's products H v go through the model: a dense H that fits one
    #: core's L2 cache is faster to multiply as it is (the size is read from the OS, 2 MiB if unknown)
    DENSE_H_BYTES = l2_cache_bytes()
    #: up to this many QP variables DAQP is the first QP method and the active-set method its
    #: fallback; above it the reverse. On the QPs of ``benchmarks/bench_mpc.py --first active-set``
    #: DAQP is faster on the saturated ones (the slow ones a period must hold) up to 300 variables
    #: (T = 100 on three channels); at 450 the two are even, and above the active-set method wins
    DAQP_MAX_VARIABLES = 300

    def __init__(self, rom: LinearROM, *, horizon: int, output_weights, input_weight: float, rate_weight: float,
                 u_max: float, antagonistic: bool = True, input_pairs=None, u_min=None):
        if horizon < 1:
            raise InvalidArgument("the MPC horizon must be at least 1")
        if u_max <= 0:
            raise InvalidArgument("u_max must be positive")
        self.rom, self.T, self.u_max = rom, horizon, float(u_max)
        rho = float(np.abs(np.linalg.eigvals(rom.A)).max()) if rom.r else 0.0
        if rho > 1 and horizon * np.log10(rho) > 8:  # condensed predictions would lose every digit
            raise NumericalFailure(self._ill_posed())
        a, c = np.ascontiguousarray(rom.A), np.ascontiguousarray(rom.C)
        w_y = np.broadcast_to(np.asarray(output_weights, float), (rom.p,)).copy()
        if (w_y < 0).any():
            raise InvalidArgument("output weights must be non-negative")
        self.input_map = antagonistic_map(rom.m, input_pairs) if antagonistic else np.eye(rom.m)  # u = G w
        self.nw = self.input_map.shape[1]
        self._channels_of_inputs = np.linalg.pinv(self.input_map)  # w = G^+ u, the least-squares channels
        self.u_low = input_lower_bounds(rom.m, u_min, self.u_max)  # (m,)
        self.w_low = channel_lower_bounds(self.input_map, self.u_low, self.u_max)  # (nw,)
        self.has_d = bool(np.abs(rom.D).max() > 0)
        self.n_blocks = horizon + 1 if self.has_d else horizon  # input blocks of the plan
        bg, dg = rom.B @ self.input_map, rom.D @ self.input_map  # (r, nw), (p, nw)
        gtg = self.input_map.T @ self.input_map  # 2 I for antagonistic pairs
        markov = channel_markov_parameters(a, bg, c, dg, horizon)
        h = 2 * (output_hessian(markov, w_y, horizon, self.n_blocks) + input_hessian(gtg, self.n_blocks, input_weight)
                 + rate_hessian(gtg, self.n_blocks, rate_weight, self.has_d))
        self.H = 0.5 * (h + h.T)
        # the linear term's pieces
        self.w_y, self.c_u, self.c_du = w_y, float(input_weight), float(rate_weight)
        self.rate_first = rate_weight * gtg  # block 0 of S^T Rd e
        self.ctw = c.T * w_y  # (r, p) = C^T W
        self.dtw = dg.T * w_y  # (nw, p) = (D G)^T W
        self.btt = np.ascontiguousarray(bg.T)  # (nw, r)
        self._a, self._dg, self._gtg = a, dg, gtg
        self._c, self._at = c, np.ascontiguousarray(a.T)
        self.fx = self._fx(a, c)
        self.stats = MPCStats()
        if not np.isfinite(self.H).all() or not np.isfinite(self.fx).all():
            raise NumericalFailure(self._ill_posed())
        # a dense H (or H^-1) that stays in a core's cache is faster to multiply than the model; a larger
        # one is not (benchmarks/bench_mpc.py times both)
        large = self.H.nbytes > self.DENSE_H_BYTES
        lq = RiccatiPlan(a, bg, c, dg, w_y, gtg, input_weight, rate_weight, horizon, self.has_d) if large else None
        self.qp = BoxQP(self.H, np.tile(self.w_low, self.n_blocks), self.u_max,
                        hmul=self.hessian_product if large else None, unconstrained=lq.solve if large else None,
                        method="daqp" if self.H.shape[0] <= self.DAQP_MAX_VARIABLES else "active-set")
        self.reset()

    def reset(self) -> None:
        """Forget the warm start: the next solve starts from no active bounds and a zero previous plan.

        Examples
        --------
        >>> from eelrom.rom import LinearROM
        >>> mpc = MPC(LinearROM([[0.5]], [[1.0]], [[1.0]], [[0.0]], 0.01), horizon=5, output_weights=1.0,
        ...           input_weight=0.0, rate_weight=0.0, u_max=1.0, antagonistic=False)
        >>> mpc.reset(); mpc.stats.solves
        0
        """
        self._active = None  # the last solve's active set, shifted one block to warm-start the next
        self._last = np.zeros((self.rom.m, self.T))
        self.qp.reset()

    def _ill_posed(self) -> str:
        rho = float(np.abs(np.linalg.eigvals(self.rom.A)).max())
        return (f"the MPC QP is ill-posed: the ROM's spectral radius is {rho:.4g}, so its predictions "
                f"over T = {self.T} steps grow like {rho:.3g}^{self.T} (above 1e8); use a shorter horizon or a "
                f"stable ROM")

    def _fx(self, a: np.ndarray, c: np.ndarray) -> np.ndarray:
        """``Gamma^T Q Phi`` (n, r): the gradient's dependence on x_0 (free responses of unit states)."""
        r, t = a.shape[0], self.T
        ys = np.empty((r, c.shape[0], t))
        x = np.eye(r)
        for i in range(t):
            x = a @ x
            ys[:, :, i] = (c @ x).T  # y_{i+1} of the free response from each unit state
        return np.stack([self._gamma_t_q(ys[col]) for col in range(r)], axis=1)

    def _gamma_t_q(self, y: np.ndarray) -> np.ndarray:
        """``Gamma^T Q y`` (n,) for an output sequence y (p, T), column i-1 holding y_i."""
        lam = _adjoint(self._a, np.ascontiguousarray(self.ctw @ y))  # lam[:, n-1] = sum_{l>=n} (A^T)^(l-n) C^T W y_l
        g = np.zeros((self.n_blocks, self.nw))
        g[: self.T] = (self.btt @ lam).T  # input j: (B G)^T lam_{j+1}
        if self.has_d:
            g[1:] += (self.dtw @ y).T[: self.n_blocks - 1]  # input j >= 1: (D G)^T W y_j
        return g.ravel()

    def hessian_product(self, v: np.ndarray) -> np.ndarray:
        """``H v`` (n,) through the model instead of the dense H: the plan's outputs by a forward
        simulation, ``Gamma^T Q`` by the adjoint recursion, and the block-diagonal and
        block-tridiagonal input terms. O(T (r^2 + p r)) operations on a few kB, where ``H @ v`` reads
        all of H (18 MB at T = 499), which the QP did several times per iteration.

        Returns
        -------
        (n,) array

        Examples
        --------
        >>> from eelrom.rom import LinearROM
        >>> rom = LinearROM(A=[[0.9]], B=[[0.1, -0.1]], C=[[1.0]], D=np.zeros((1, 2)), dt=0.01)  # one antagonistic pair
        >>> mpc = MPC(rom, horizon=20, output_weights=1.0, input_weight=1e-4, rate_weight=0.0, u_max=2.0)
        >>> x0, yref, u_prev = np.zeros(1), np.ones((1, 20)), np.zeros(2)
        >>> v = np.ones(mpc.H.shape[0])
        >>> bool(np.allclose(mpc.hessian_product(v), mpc.H @ v))
        True
        """
        w = v.reshape(self.n_blocks, self.nw)
        y = self._c @ _forced_states(self._at, self.btt, w, self.T)
        if self.has_d:
            y += self._dg @ w[1:self.T + 1].T  # y_i also holds D u_i, i = 1..T
        g = self._gamma_t_q(y).reshape(self.n_blocks, self.nw) + self.c_u * w @ self._gtg
        dw = w.copy()  # S w: rates u_i - u_{i-1} (u_{-1} enters f, not H)
        dw[1:] -= w[:-1]
        if self.has_d:
            dw[-1] = 0.0  # no rate term for u_T
        dw[:-1] -= dw[1:]  # S^T (S w)
        g += self.c_du * dw @ self._gtg
        return 2 * g.ravel()

    def gradient(self, x0: np.ndarray, yref: np.ndarray, u_prev: np.ndarray) -> np.ndarray:
        """Linear term f (n,) of the QP for this step.

        Returns
        -------
        (n,) array
            ``n = n_blocks * nw``: the independent channels over the plan's input blocks.

        Examples
        --------
        >>> from eelrom.rom import LinearROM
        >>> rom = LinearROM(A=[[0.9]], B=[[0.1, -0.1]], C=[[1.0]], D=np.zeros((1, 2)), dt=0.01)  # one antagonistic pair
        >>> mpc = MPC(rom, horizon=20, output_weights=1.0, input_weight=1e-4, rate_weight=0.0, u_max=2.0)
        >>> x0, yref, u_prev = np.zeros(1), np.ones((1, 20)), np.zeros(2)
        >>> mpc.gradient(x0, yref, u_prev).shape
        (20,)
        """
        w_prev = self._channels_of_inputs @ np.asarray(u_prev, float)
        f = self.fx @ x0 - self._gamma_t_q(yref)
        f[: self.nw] -= self.rate_first @ w_prev
        return 2 * f

    def objective(self, u: np.ndarray, x0: np.ndarray, yref: np.ndarray, u_prev: np.ndarray) -> float:
        """The MPC cost of a plan ``u`` (m, T), or (m, T+1) when D != 0, by direct simulation.

        Returns
        -------
        float

        Examples
        --------
        >>> from eelrom.rom import LinearROM
        >>> rom = LinearROM(A=[[0.9]], B=[[0.1, -0.1]], C=[[1.0]], D=np.zeros((1, 2)), dt=0.01)  # one antagonistic pair
        >>> mpc = MPC(rom, horizon=20, output_weights=1.0, input_weight=1e-4, rate_weight=0.0, u_max=2.0)
        >>> x0, yref, u_prev = np.zeros(1), np.ones((1, 20)), np.zeros(2)
        >>> plan = mpc.solve(x0, yref, u_prev)
        >>> w, f = plan[0], mpc.gradient(x0, yref, u_prev)  # the QP's value differs by the constant |y*|^2_Wy
        >>> bool(np.isclose(mpc.objective(plan, x0, yref, u_prev), 0.5 * w @ mpc.H @ w + f @ w + 20.0))
        True
        """
        rom = self.rom
        x = np.asarray(x0, float)
        prev = np.asarray(u_prev, float)
        cost = 0.0
        for i in range(self.T):
            ui = u[:, i]
            cost += self.c_u * ui @ ui + self.c_du * (ui - prev) @ (ui - prev)
            x = rom.A @ x + rom.B @ ui
            nxt = u[:, i + 1] if i + 1 < u.shape[1] else np.zeros(rom.m)
            e = rom.C @ x + rom.D @ nxt - yref[:, i]
            cost += e @ (self.w_y * e)
            prev = ui
        if u.shape[1] > self.T:  # u_T, which only enters y_T through D
            cost += self.c_u * u[:, self.T] @ u[:, self.T]
        return float(cost)

    def solve(self, x0, yref, u_prev) -> np.ndarray:
        """Optimal plan ``u`` (m, T) = u_k .. u_{k+T-1} for ``x0`` (r,), ``yref`` (p, T), ``u_prev`` (m,).

        On a solver failure the previous plan shifted by one step is returned and
        counted in ``stats.failures``.

        Returns
        -------
        (m, T) array
            Within the bounds and the antagonistic map; ``last_full`` also holds ``u_T`` when D != 0.

        Examples
        --------
        >>> from eelrom.rom import LinearROM
        >>> rom = LinearROM(A=[[0.9]], B=[[0.1, -0.1]], C=[[1.0]], D=np.zeros((1, 2)), dt=0.01)  # one antagonistic pair
        >>> mpc = MPC(rom, horizon=20, output_weights=1.0, input_weight=1e-4, rate_weight=0.0, u_max=2.0)
        >>> x0, yref, u_prev = np.zeros(1), np.ones((1, 20)), np.zeros(2)
        >>> plan = mpc.solve(x0, yref, u_prev)
        >>> plan.shape, bool(np.allclose(plan[1], -plan[0])), float(np.abs(plan).max())
        ((2, 20), True, 2.0)
        """
        yref = np.asarray(yref, float)
        if yref.shape != (self.rom.p, self.T):
            raise InvalidArgument(f"yref must be (p, T) = ({self.rom.p}, {self.T}), got {yref.shape}")
        t0 = time.perf_counter()
        f = self.gradient(np.asarray(x0, float), yref, u_prev)
        guess = None if self._active is None else np.concatenate([self._active[self.nw:], self._active[-self.nw:]])
        try:
            res = self.qp.solve(f, guess)
            w, self._active = res.x, res.active
        except QPFailed:
            w = None
        self.stats.solves += 1
        self.stats.seconds.append(time.perf_counter() - t0)
        if w is None or not np.all(np.isfinite(w)):
            self.stats.failures += 1
            self._active = None
            shifted = np.concatenate([self._last[:, 1:], self._last[:, -1:]], axis=1)
            self._last = shifted
            return shifted
        wb = w.reshape(self.n_blocks, self.nw)
        self.last_full = np.clip(self.input_map @ wb.T, self.u_low[:, None], self.u_max)  # includes u_T when D != 0
        self._last = self.last_full[:, : self.T]
        return self._last
