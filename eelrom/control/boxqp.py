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
from dataclasses import dataclass
from typing import Callable

import numpy as np
import scipy.linalg as sl
from scipy.linalg.blas import dsymv

from ..errors import InvalidArgument, NumericalFailure, QPFailed


@dataclass(frozen=True)
class QPResult:
    """A box QP's optimum.

    Attributes
    ----------
    x : (n,) the minimizer
    active : (n,) int8, +1 where x is at ``hi``, -1 at ``lo``, 0 free
    iterations : the answering method's iterations on this QP
    method : which method answered, ``"active-set"`` or ``"daqp"``
    """

    x: np.ndarray
    active: np.ndarray
    iterations: int
    method: str


class BoxQP:
    """A box QP ``min 1/2 x'Hx + f'x``, ``lo <= x <= hi``, with a fixed positive definite ``H``, solved
    for each new ``f`` by a first method with the other one as its fallback.

    Parameters
    ----------
    H : (n, n) symmetric positive definite
    lo, hi : (n,) or scalar bounds, lo < hi
    max_iter : active-set iterations before the fallback
    method : ``"active-set"`` (DAQP the fallback) or ``"daqp"`` (the active-set method the fallback)
    hmul : ``v (n,) -> H v``, e.g. a structured product cheaper than the dense one (default ``H.dot``)
    unconstrained : ``f (n,) -> -H^-1 f``, the unconstrained optimum, e.g. by a recursion that
        reads less memory than the dense ``H^-1`` (default: a symmetric product with ``H^-1``)

    Examples
    --------
    >>> qp = BoxQP(np.eye(2), -1.0, 1.0)
    >>> r = qp.solve(np.array([-3.0, 0.5]))
    >>> r.x.tolist(), r.active.tolist(), r.method
    ([1.0, -0.5], [1, 0], 'active-set')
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
        self.xtol = 1e-10 * (self.hi - self.lo)
        self.active_set, self.daqp = ActiveSetMethod(self, max_iter), DaqpMethod(self)
        self.fallbacks = 0  # QPs the first method did not solve

    @property
    def iterations(self) -> int:
        """The active-set method's iterations over all solves."""
        return self.active_set.iterations

    @property
    def restarts(self) -> int:
        """Warm starts of the active-set method that did not converge and were retried cold."""
        return self.active_set.restarts

    def solve(self, f: np.ndarray, active: np.ndarray | None = None) -> QPResult:
        """The optimum for the linear term ``f`` (n,).

        ``active`` is the guess of the active set (e.g. the previous step's, shifted); without it the
        guess is the unconstrained optimum's violated bounds. DAQP, when it is the ``method``,
        warm-starts from its own last working set instead.

        Returns
        -------
        QPResult

        Raises
        ------
        QPFailed
            When neither method solves the QP.
        """
        f = np.asarray(f, float)
        first, second = ((self.daqp, self.active_set) if self.method == "daqp" else (self.active_set, self.daqp))
        out = first.solve(f, active)
        if out is None:
            self.fallbacks += 1
            out = second.solve(f, active)
        if out is None:
            raise QPFailed("neither the active-set method nor DAQP solved the MPC QP")
        return out

    def reset(self) -> None:
        """Forget DAQP's working set, so a new loop's solves do not depend on an earlier loop's."""
        self.daqp.reset()

    def use_dense_products(self) -> None:
        """Multiply with the assembled ``H`` and ``H^-1`` from now on, whatever ``hmul`` and
        ``unconstrained`` were given (the benchmarks compare both)."""
        self.hmul, self.unconstrained = self.H.dot, self._dense_unconstrained

    def _dense_unconstrained(self, f: np.ndarray) -> np.ndarray:
        """``-H^-1 f`` in one pass over half of ``H^-1`` (symmetric: BLAS symv reads one triangle)."""
        return -dsymv(1.0, self._hinv_columns, f, lower=1)


class ActiveSetMethod:
    """The primal-dual active-set method of the module docstring on the QP ``qp``.

    Parameters
    ----------
    qp : the :class:`BoxQP` (its H, H^-1, products and bounds)
    max_iter : iterations before a solve gives up
    """

    def __init__(self, qp: BoxQP, max_iter: int = 100):
        self.qp, self.max_iter = qp, int(max_iter)
        self._h_max = float(np.abs(qp.H).max())
        self.iterations = 0  # over all solves
        self.restarts = 0  # warm starts that did not converge and were retried cold
        self.restart = True  # retry a failed warm start from the cold guess

    def solve(self, f: np.ndarray, active: np.ndarray | None) -> QPResult | None:
        """The iteration from ``active`` and, if that fails, once from the cold guess.

        Returns
        -------
        QPResult or None
            None when neither converged.
        """
        before = self.iterations
        out = self._iterate(f, active)
        if out is None and active is not None and self.restart:
            self.restarts += 1
            out = self._iterate(f, None)
        return None if out is None else QPResult(*out, self.iterations - before, "active-set")

    def _iterate(self, f: np.ndarray, active: np.ndarray | None):
        """The primal-dual active-set iteration from ``active`` (None: the unconstrained optimum's
        violated bounds); ``(x, s)``, or None when it did not converge in ``max_iter`` iterations."""
        qp = self.qp
        x_unc = functools.cache(lambda: self.qp.unconstrained(f))  # made only if an iteration needs it
        if active is None:
            s = np.zeros(len(f), np.int8)
            s[x_unc() > qp.hi] = 1
            s[x_unc() < qp.lo] = -1
        else:
            s = np.asarray(active, np.int8).copy()
        for _ in range(self.max_iter):
            self.iterations += 1
            x, mu = self._equality_solve(f, s, x_unc)
            nxt = s.copy()
            free = s == 0
            nxt[free & (x > qp.hi + qp.xtol)] = 1
            nxt[free & (x < qp.lo - qp.xtol)] = -1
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

    def _equality_solve(self, f, s, x_unc):
        """``x`` with ``x_A`` at its bounds minimizing over ``x_F``, and multipliers ``mu = -(Hx + f)`` on A."""
        qp = self.qp
        act, free = np.flatnonzero(s), np.flatnonzero(s == 0)
        mu = np.zeros_like(f)
        if not len(act):
            return x_unc().copy(), mu
        x_a = np.where(s[act] > 0, qp.hi[act], qp.lo[act])
        if len(free) <= len(act):  # factor H_FF
            x = np.zeros_like(f)
            x[act] = x_a
            if len(free):  # products H x instead of gathering H's F x A block
                rhs = -(f[free] + qp.hmul(x)[free])
                h_ff = qp.H[np.ix_(free, free)]
                x[free] = sl.cho_solve(sl.cho_factor(h_ff, lower=True, check_finite=False), rhs, check_finite=False)
            mu[act] = -(qp.hmul(x) + f)[act]
        else:  # x = x_unc - (H^-1)_{:,A} z with (H^-1)_AA z = x_unc_A - x_A, and mu_A = z
            k_aa = qp.Hinv[np.ix_(act, act)]
            z = sl.cho_solve(sl.cho_factor(k_aa, lower=True, check_finite=False), x_unc()[act] - x_a,
                             check_finite=False)
            mu[act] = z
            x = x_unc() - z @ qp.Hinv[act]  # H^-1 is symmetric: its rows A, fewer than half of it
            x[act] = x_a
        return x, mu

    def _kkt_ok(self, x, f, s) -> bool:
        """The converged point's stationarity on the free set, from the true gradient."""
        g = self.qp.hmul(x) + f
        scale = np.abs(f).max() + self._h_max * np.abs(x).max() + 1e-300
        return bool(np.abs(g[s == 0]).max(initial=0.0) <= 1e-8 * scale)


class DaqpMethod:
    """DAQP (Arnström, Bemporad & Axehill 2022) on the QP ``qp``, set up on first use and warm-started
    by its own working set.

    Parameters
    ----------
    qp : the :class:`BoxQP`
    """

    def __init__(self, qp: BoxQP):
        self.qp, self._model = qp, None
        self._hi_inner, self._lo_inner = qp.hi - qp.xtol, qp.lo + qp.xtol

    def reset(self) -> None:
        """Forget the working set."""
        self._model = None

    def solve(self, f: np.ndarray, active=None) -> QPResult | None:
        """The optimum for ``f`` (``active`` is not used: DAQP keeps its own working set).

        Returns
        -------
        QPResult or None
            None when DAQP fails.
        """
        import daqp

        if self._model is None:
            model = daqp.Model()
            if model.setup(self.qp.H, f, np.zeros((0, len(f))), self.qp.hi, self.qp.lo)[0] < 0:
                return None  # DAQP cannot take this H: the other method's answer stands alone
            self._model = model
        else:
            self._model.update(f=f)
        x, _, flag, info = self._model.solve()
        x = np.asarray(x, float)
        if flag < 1 or not np.isfinite(x @ x):  # |x| is bounded by the box, so x'x overflows only on inf or NaN
            self._model = None  # its working set is no guide for the next QP
            return None
        upper, lower = x >= self._hi_inner, x <= self._lo_inner
        s = upper.astype(np.int8) - lower
        # a bound within xtol is active, and x sits on it exactly, as the active-set method leaves it
        x = np.where(upper, self.qp.hi, np.where(lower, self.qp.lo, x))
        return QPResult(x, s, int(info.get("iterations", 0)) if isinstance(info, dict) else 0, "daqp")
