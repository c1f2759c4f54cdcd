"""Box-constrained QP with a fixed Hessian: ``min 1/2 x'Hx + f'x`` subject to ``lo <= x <= hi``.

The MPC solves this QP once per step with the same ``H`` and a new ``f``. The
solver is the primal-dual active-set method (Hintermüller, Ito & Kunisch 2002,
a semismooth Newton method): given a guess of which bounds are active, it
solves the equality-constrained problem exactly, then moves every free
variable that crossed a bound onto it and frees every bound whose multiplier
has the wrong sign, until the sets repeat. The sets then satisfy the KKT
conditions exactly (up to rounding), so a converged answer is the QP's optimum.

Each iteration costs one Cholesky factorization of the smaller of two blocks:
``H_FF`` on the free set F, or ``(H^-1)_AA`` on the active set A with
``H^-1`` precomputed. A receding-horizon loop warm-starts from the previous
step's sets shifted by one block, so a saturated plan, whose active set changes
by many bounds at once, converges in a few iterations where DAQP, which adds or
drops one constraint per iteration, needs one per change (``benchmarks/bench_mpc.py``
prints both on the same QPs).

The method can cycle on Hessians that are not M-matrices. When a warm-started
solve has not converged after ``max_iter`` iterations (or its answer fails the
KKT check), it starts once more from the unconstrained optimum's violated bounds
(counted in ``restarts``): a saturated plan's shifted sets can be a worse start
than that. Only when this fails too is the solve handed to DAQP, set up on first
use, and counted in ``fallbacks``; on the MPC's large QPs DAQP is far slower than
the iterations. Some QPs of an unstable ROM oscillate for dozens of iterations
before they settle, so ``max_iter`` is 100 rather than a few tens
(``benchmarks/bench_loop_qp.py`` replays a stored loop's QPs with and without the
restart, and with a lower ``max_iter``).

On small QPs (a few hundred variables) DAQP, warm-started by its own working set, is
faster than this method's factorizations and Python steps; ``method="daqp"`` makes it the
first method and this one its fallback (``MPC`` chooses by size, ``benchmarks/bench_mpc.py``
times both).
"""

from __future__ import annotations

import functools
from typing import Callable

import numpy as np
import scipy.linalg as sl
from scipy.linalg.blas import dsymv

from ..errors import InvalidArgument, NumericalFailure, QPFailed


class BoxQP:
    """Warm-started primal-dual active-set solver for a fixed positive definite ``H``.

    Parameters
    ----------
    H : (n, n) symmetric positive definite
    lo, hi : (n,) or scalar bounds, lo < hi
    max_iter : active-set iterations before falling back to DAQP
    method : ``"active-set"`` (DAQP the fallback) or ``"daqp"`` (the active-set method the fallback)
    hmul : ``v (n,) -> H v``, e.g. a structured product cheaper than the dense one (default ``H.dot``)
    unconstrained : ``f (n,) -> -H^-1 f``, the unconstrained optimum, e.g. by a recursion that
        reads less memory than the dense ``H^-1`` (default: a symmetric product with ``H^-1``)
    """

    def __init__(self, H: np.ndarray, lo, hi, max_iter: int = 100,
                 hmul: Callable[[np.ndarray], np.ndarray] | None = None,
                 unconstrained: Callable[[np.ndarray], np.ndarray] | None = None, method: str = "active-set"):
        if method not in ("active-set", "daqp"):
            raise InvalidArgument(f"box QP method {method!r} unknown: active-set or daqp")
        self.method = method
        self.H = np.ascontiguousarray(H, dtype=float)
        self.hmul = hmul if hmul is not None else self.H.dot
        n = self.H.shape[0]
        self.lo = np.broadcast_to(np.asarray(lo, float), (n,)).copy()
        self.hi = np.broadcast_to(np.asarray(hi, float), (n,)).copy()
        if not (self.lo < self.hi).all():
            raise InvalidArgument("box QP bounds need lo < hi")
        try:
            chol = sl.cho_factor(self.H, lower=True)
        except np.linalg.LinAlgError as exc:
            raise NumericalFailure("the MPC QP's Hessian is not positive definite") from exc
        hinv = sl.cho_solve(chol, np.eye(n))
        self.Hinv = 0.5 * (hinv + hinv.T)
        self._hinv_columns = self.Hinv.T  # the same memory in Fortran order, which symv takes without a copy
        self.unconstrained = unconstrained if unconstrained is not None else self._dense_unconstrained
        self._h_max = float(np.abs(self.H).max())
        self.max_iter = int(max_iter)
        self.xtol = 1e-10 * (self.hi - self.lo)
        self._hi_inner, self._lo_inner = self.hi - self.xtol, self.lo + self.xtol
        self.iterations = 0  # over all solves
        self.restarts = 0  # warm starts that did not converge and were retried cold
        self.fallbacks = 0
        self.restart = True  # retry a failed warm start from the cold guess before DAQP
        self._daqp = None

    def solve(self, f: np.ndarray, active: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Optimum ``x`` (n,) and its active set (n,) int8 (+1 at hi, -1 at lo, 0 free).

        ``active`` is the guess of the active set (e.g. the previous step's, shifted);
        without it the guess is the unconstrained optimum's violated bounds. DAQP, when it is
        the ``method``, warm-starts from its own last working set instead. Raises
        :class:`~eelrom.errors.QPFailed` when neither method solves the QP.
        """
        f = np.asarray(f, float)
        first, second = ((self._daqp_solve, self._active_set) if self.method == "daqp"
                         else (self._active_set, self._daqp_solve))
        out = first(f, active)
        if out is None:
            self.fallbacks += 1
            out = second(f, active)
        if out is None:
            raise QPFailed("neither the active-set method nor DAQP solved the MPC QP")
        return out

    def reset(self) -> None:
        """Forget DAQP's working set, so a new loop's solves do not depend on an earlier loop's."""
        self._daqp = None

    def _active_set(self, f: np.ndarray, active: np.ndarray | None):
        """The primal-dual active-set iteration from ``active`` and, if that fails, once from the cold
        guess; ``(x, s)``, or None when neither converged."""
        out = self._iterate(f, active)
        if out is None and active is not None and self.restart:
            self.restarts += 1
            out = self._iterate(f, None)
        return out

    def _iterate(self, f: np.ndarray, active: np.ndarray | None):
        """The primal-dual active-set iteration from ``active`` (None: the unconstrained optimum's
        violated bounds); ``(x, s)``, or None when it did not converge in ``max_iter`` iterations."""
        x_unc = functools.cache(lambda: self.unconstrained(f))  # made only if an iteration needs it
        if active is None:
            s = np.zeros(len(f), np.int8)
            s[x_unc() > self.hi] = 1
            s[x_unc() < self.lo] = -1
        else:
            s = np.asarray(active, np.int8).copy()
        for _ in range(self.max_iter):
            self.iterations += 1
            x, mu = self._equality_solve(f, s, x_unc)
            nxt = s.copy()
            free = s == 0
            nxt[free & (x > self.hi + self.xtol)] = 1
            nxt[free & (x < self.lo - self.xtol)] = -1
            nxt[(s == 1) & (mu < 0)] = 0
            nxt[(s == -1) & (mu > 0)] = 0
            if np.array_equal(nxt, s):
                # with no bound active x is the unconstrained optimum, stationary by construction (its
                # solvers are tested against a dense solve); otherwise the equality solve is checked
                if not s.any() or self._kkt_ok(x, f, s):
                    return x, s
                return None
            s = nxt
        return None

    def use_dense_products(self) -> None:
        """Multiply with the assembled ``H`` and ``H^-1`` from now on, whatever ``hmul`` and
        ``unconstrained`` were given (the benchmarks compare both)."""
        self.hmul, self.unconstrained = self.H.dot, self._dense_unconstrained

    def _dense_unconstrained(self, f: np.ndarray) -> np.ndarray:
        """``-H^-1 f`` in one pass over half of ``H^-1`` (symmetric: BLAS symv reads one triangle)."""
        return -dsymv(1.0, self._hinv_columns, f, lower=1)

    def _equality_solve(self, f, s, x_unc):
        """``x`` with ``x_A`` at its bounds minimizing over ``x_F``, and multipliers ``mu = -(Hx + f)`` on A."""
        act, free = np.flatnonzero(s), np.flatnonzero(s == 0)
        mu = np.zeros_like(f)
        if not len(act):
            return x_unc().copy(), mu
        x_a = np.where(s[act] > 0, self.hi[act], self.lo[act])
        if len(free) <= len(act):  # factor H_FF
            x = np.zeros_like(f)
            x[act] = x_a
            if len(free):  # products H x instead of gathering H's F x A block
                rhs = -(f[free] + self.hmul(x)[free])
                h_ff = self.H[np.ix_(free, free)]
                x[free] = sl.cho_solve(sl.cho_factor(h_ff, lower=True, check_finite=False), rhs, check_finite=False)
            mu[act] = -(self.hmul(x) + f)[act]
        else:  # x = x_unc - (H^-1)_{:,A} z with (H^-1)_AA z = x_unc_A - x_A, and mu_A = z
            k_aa = self.Hinv[np.ix_(act, act)]
            z = sl.cho_solve(sl.cho_factor(k_aa, lower=True, check_finite=False), x_unc()[act] - x_a,
                             check_finite=False)
            mu[act] = z
            x = x_unc() - z @ self.Hinv[act]  # H^-1 is symmetric: its rows A, fewer than half of it
            x[act] = x_a
        return x, mu

    def _kkt_ok(self, x, f, s) -> bool:
        """The converged point's stationarity on the free set, from the true gradient."""
        g = self.hmul(x) + f
        scale = np.abs(f).max() + self._h_max * np.abs(x).max() + 1e-300
        return bool(np.abs(g[s == 0]).max(initial=0.0) <= 1e-8 * scale)

    def _daqp_solve(self, f: np.ndarray, active=None):
        """DAQP on the same QP, set up on first use and warm-started by its own working set;
        ``(x, s)``, or None when it fails."""
        import daqp

        if self._daqp is None:
            model = daqp.Model()
            if model.setup(self.H, f, np.zeros((0, len(f))), self.hi, self.lo)[0] < 0:
                return None  # DAQP cannot take this H: the other method's answer stands alone
            self._daqp = model
        else:
            self._daqp.update(f=f)
        x, _, flag, _ = self._daqp.solve()
        x = np.asarray(x, float)
        if flag < 1 or not np.isfinite(x @ x):  # |x| is bounded by the box, so x'x overflows only on inf or NaN
            self._daqp = None  # its working set is no guide for the next QP
            return None
        upper, lower = x >= self._hi_inner, x <= self._lo_inner
        s = upper.astype(np.int8) - lower
        # a bound within xtol is active, and x sits on it exactly, as the active-set method leaves it
        return np.where(upper, self.hi, np.where(lower, self.lo, x)), s
