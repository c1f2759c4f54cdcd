"""Sparse linear solves of the FEM: SPD systems of the time step, general ones of the statics.

The time step's matrix changes slowly from step to step, so :class:`LinearSolver`
runs CG preconditioned by an old Cholesky factor (PARDISO in float32, or SuperLU),
rotated to the current frame, and refactors only when that pays; :class:`GeneralLU`
factors the nonsymmetric tangents of the follower-load statics.
"""

from __future__ import annotations

import ctypes
import os
import time
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from ..errors import ConfigError, NumericalFailure


def factorize(a: sp.spmatrix):
    """Sparse LU of a symmetric positive definite matrix with a symmetric fill-reducing order (SuperLU).

    Returns
    -------
    GeneralLU
        Its ``solve(b)`` gives ``A^-1 b``.
    """
    return spla.splu(a.tocsc(), permc_spec="MMD_AT_PLUS_A", diag_pivot_thresh=0.0,
                     options={"SymmetricMode": True})


class GeneralLU:
    """LU of a general (nonsymmetric) sparse matrix for the static solves, whose follower-load
    tangent is not symmetric: SuperLU up to :attr:`SUPERLU_MAX` unknowns, PARDISO (real
    nonsymmetric, with its default pivoting, scaling and refinement) above where pypardiso is
    installed: SuperLU is faster on small meshes and does not finish on the desktop mesh in
    minutes, where PARDISO takes about a second per factorization."""

    SUPERLU_MAX = 20_000

    def __init__(self, a: sp.spmatrix):
        self._a = sp.csr_matrix(a)
        if a.shape[0] > self.SUPERLU_MAX and pardiso_available():
            self._pardiso = pardiso_solver(mtype=11)
            self._pardiso.factorize(self._a)
        else:
            self._pardiso, self._lu = None, spla.splu(self._a.tocsc(), permc_spec="MMD_AT_PLUS_A")

    def solve(self, b: np.ndarray) -> np.ndarray:
        """``A^-1 b`` for b (n,).

        Returns
        -------
        (n,) ndarray
        """
        if self._pardiso is None:
            return self._lu.solve(b)
        return self._pardiso.solve(self._a, np.asarray(b, float))

    def __del__(self):
        if getattr(self, "_pardiso", None) is not None:
            try:
                self._pardiso.free_memory(everything=True)
            except Exception:  # interpreter shutdown
                pass


def quiet_openmp() -> None:
    """Make idle OpenMP threads sleep at once instead of spinning (a value the user set is kept).

    After each parallel region Intel's OpenMP (MKL's PARDISO) spins 200 ms by default and GNU's
    (numba's threaded element pass) for a while too; spinning, they take a core from the
    step's other work or from each other, and the free-core count a new simulator reads
    (:func:`free_cores`) sees the core as busy. ``KMP_BLOCKTIME=0`` and
    ``OMP_WAIT_POLICY=PASSIVE`` are read when each runtime starts, which can be before the
    first PARDISO call (threadpoolctl's look at MKL starts it), so this runs at import.
    """
    for name, value in (("KMP_BLOCKTIME", "0"), ("OMP_WAIT_POLICY", "PASSIVE")):
        if name not in os.environ:
            os.environ[name] = OPENMP_SET[name] = value


#: the variables :func:`quiet_openmp` set, the user not having set them
OPENMP_SET: dict[str, str] = {}
quiet_openmp()


def pardiso_available() -> bool:
    """True when MKL PARDISO can be loaded (pypardiso is installed).

    Returns
    -------
    bool
    """
    try:
        import pypardiso  # noqa: F401  (MKL; x86_64 only)
    except (ImportError, OSError):
        return False
    return True


def pardiso_solver(mtype: int):
    """A new ``pypardiso.PyPardisoSolver`` of matrix type ``mtype``.

    pypardiso looks for MKL by a recursive glob of the Python environment at every solver it
    makes (``benchmarks/bench_setup.py`` times it), unless ``PYPARDISO_MKL_RT`` names the library;
    the library the import found is put there, so a process looks once.

    Returns
    -------
    pypardiso.PyPardisoSolver
    """
    import pypardiso

    name = getattr(pypardiso.ps.libmkl, "_name", None)
    if name and os.path.exists(name):
        os.environ.setdefault("PYPARDISO_MKL_RT", name)
    return pypardiso.PyPardisoSolver(mtype=mtype)


class PardisoCholesky:
    """Cholesky of SPD matrices of one sparsity pattern by MKL PARDISO (MKL located by pypardiso).

    The fill-reducing order and symbolic analysis (phase 11) are done for the first
    matrix only; :meth:`refactor` repeats just the numerical factorization (phase 22)
    and :meth:`solve` the triangular solves (phase 33), both on every core.
    ``single=True`` factors in float32: half the memory traffic per solve and a
    factor good to about 1e-2, enough for a CG preconditioner.

    iparm is given in full (iparm[0] = 1): with an all-zero iparm PARDISO takes its
    defaults, among them two steps of iterative refinement in every solve.
    """

    def __init__(self, a: sp.spmatrix, single: bool = False):
        self._lib = pardiso_solver(mtype=2)  # finds mkl_rt; owns the handle pt
        self._dtype = np.float32 if single else np.float64
        iparm = np.zeros(64, dtype=np.int32)
        iparm[0] = 1  # iparm given, not defaults
        iparm[1] = 2  # nested dissection (METIS) ordering
        iparm[7] = 0  # no iterative refinement: CG around the factor takes care of the residual
        iparm[9] = 8  # pivot perturbation 1e-8 (unused for SPD)
        iparm[17] = iparm[18] = -1  # report the factor's nonzeros and its factorization's Mflop
        iparm[27] = 1 if single else 0
        iparm[34] = 1  # zero-based indices
        self._iparm = iparm
        self._one, self._zero, self._mtype = (ctypes.byref(ctypes.c_int32(v)) for v in (1, 0, 2))
        self._pattern = None
        self.refactor(a)

    def _call(self, phase: int, b: np.ndarray) -> np.ndarray:
        x, err = np.zeros_like(b), ctypes.c_int32(0)
        pt, n, data, indptr, indices, perm, iparm = self._args
        one, void = self._one, ctypes.c_void_p
        self._lib._mkl_pardiso(pt, one, one, self._mtype, ctypes.byref(ctypes.c_int32(phase)), n, data, indptr,
                               indices, perm, one, iparm, self._zero, b.ctypes.data_as(void), x.ctypes.data_as(void),
                               ctypes.byref(err))
        if err.value != 0:
            raise NumericalFailure(f"PARDISO phase {phase} failed with error {err.value} (-4: the matrix is not "
                              "positive definite); integrator.factorization: superlu is the alternative")
        return x

    def _pointers(self) -> None:
        """The call's arguments that stay fixed between factorizations, as ctypes pointers (made once:
        converting them on every solve cost about a millisecond per quick-mesh step)."""
        lib, i32 = self._lib, ctypes.POINTER(ctypes.c_int32)
        self._args = (lib.pt.ctypes.data_as(ctypes.POINTER(lib._pt_type[0])),
                      ctypes.byref(ctypes.c_int32(len(self._indptr) - 1)), self._data.ctypes.data_as(ctypes.c_void_p),
                      self._indptr.ctypes.data_as(i32), self._indices.ctypes.data_as(i32),
                      lib.perm.ctypes.data_as(i32), self._iparm.ctypes.data_as(i32))

    def refactor(self, a: sp.spmatrix) -> None:
        """Numerical factorization of ``a`` (n, n), SPD; the analysis is redone only for a new pattern."""
        a = sp.csr_matrix(a)
        if not a.has_sorted_indices:
            a = a.sorted_indices()
        same = self._pattern is not None and (
            (a.indices is self._pattern[1] or np.array_equal(a.indices, self._pattern[1]))
            and np.array_equal(a.indptr, self._pattern[0]))
        if not same:
            rows = np.repeat(np.arange(a.shape[0]), np.diff(a.indptr))
            self._upper = np.flatnonzero(a.indices >= rows)  # CSR positions of the upper triangle
            counts = np.bincount(rows[self._upper], minlength=a.shape[0])
            self._indptr = np.concatenate([[0], np.cumsum(counts)]).astype(np.int32)
            self._indices = a.indices[self._upper].astype(np.int32)
            self._pattern = (a.indptr, a.indices)
        self._data = a.data[self._upper].astype(self._dtype)
        self._pointers()
        zero = np.zeros(a.shape[0], self._dtype)
        if not same:
            self._call(11, zero)
        self._call(22, zero)

    @property
    def factor_size(self) -> tuple[int, int]:
        """(nonzeros of the factor, Mflop of one numerical factorization), as PARDISO's analysis counted them."""
        return int(self._iparm[17]), int(self._iparm[18])

    def solve(self, b: np.ndarray) -> np.ndarray:
        """``A^-1 b`` for b (n,), float64 in and out.

        Returns
        -------
        (n,) ndarray
        """
        return self._call(33, np.ascontiguousarray(b, dtype=self._dtype)).astype(float, copy=False)

    def __del__(self):
        try:
            self._call(-1, np.zeros(1, self._dtype))  # release PARDISO's memory
        except Exception:  # interpreter shutdown
            pass


def blas_controller(api: str):
    """threadpoolctl's controller of one loaded BLAS ('openblas': numpy's; 'mkl': PARDISO's), or None.

    Returns
    -------
    threadpoolctl controller or None
    """
    from threadpoolctl import ThreadpoolController

    ctl = ThreadpoolController().select(internal_api=api)
    return ctl if ctl.lib_controllers else None


def free_cores(sample: float = 0.1) -> int:
    """How many CPUs of this process's affinity set were at least half idle over ``sample`` seconds.

    Read from two snapshots of ``/proc/stat`` (idle and iowait against all jiffies per CPU); at
    least 1, and every CPU of the set where ``/proc/stat`` cannot be read (not Linux).

    Returns
    -------
    int
    """
    cpus = sorted(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else list(range(os.cpu_count() or 1))

    def snapshot():
        out = {}
        with open("/proc/stat") as f:
            for line in f:
                name, *fields = line.split()
                if name.startswith("cpu") and name[3:].isdigit():
                    v = [int(x) for x in fields]
                    out[int(name[3:])] = (v[3] + v[4], sum(v[:8]))
        return out

    try:
        a = snapshot()
        time.sleep(sample)
        b = snapshot()
    except (OSError, ValueError, IndexError):
        return len(cpus)
    idle = 0
    for c in cpus:
        if c in a and c in b and b[c][1] > a[c][1]:
            idle += (b[c][0] - a[c][0]) / (b[c][1] - a[c][1]) >= 0.5
    return max(idle, 1)


def step_mkl_threads() -> int | None:
    """MKL threads for the time step's PARDISO calls: the free cores now (:func:`free_cores`), or
    None (MKL's own choice) when ``MKL_NUM_THREADS`` or ``OMP_NUM_THREADS`` is set, as in the
    pipeline's one-thread workers. With another process on one of two cores, two PARDISO
    threads wait on each other at every solve (``benchmarks/bench_fom.py --shared`` times it).

    Returns
    -------
    int or None
    """
    if os.environ.get("MKL_NUM_THREADS") or os.environ.get("OMP_NUM_THREADS"):
        return None
    return free_cores()


@dataclass
class SolverStats:
    """Counters of the linear solver over a run."""

    solves: int = 0
    factorizations: int = 0
    cg_iterations: int = 0
    max_relative_residual: float = 0.0
    seconds: float = 0.0

    def as_dict(self) -> dict:
        """The statistics as plain values.

        Returns
        -------
        dict
            The counters and times by name, for an artifact's attributes.
        """
        return dict(self.__dict__)


#: a numerical factorization's cost in preconditioned CG iterations: PARDISO reuses its symbolic
#: analysis, SuperLU orders and factors from scratch each time (``integrator.refactor_cost``
#: overrides it; ``benchmarks/bench_fom.py`` prints the factorizations and CG iterations per step).
REFACTOR_COST = {"pardiso": 6.0, "superlu": 40.0}


def resolve_factorization(factorization: str) -> str:
    """'pardiso' or 'superlu' for a configured 'auto' | 'pardiso' | 'superlu'.

    'auto' takes PARDISO where pypardiso is installed (faster on every mesh measured but
    the smallest; ``benchmarks/bench_fom.py`` prints both).

    Returns
    -------
    str
    """
    if factorization == "auto":
        return "pardiso" if pardiso_available() else "superlu"
    if factorization == "pardiso" and not pardiso_available():
        raise ConfigError("integrator.factorization: pardiso needs pypardiso and MKL (x86_64); use superlu or auto")
    return factorization


def pcg(a: sp.spmatrix, b: np.ndarray, x0: np.ndarray | None, precondition, tol: float, maxiter: int,
        budget: float | None = None) -> tuple[np.ndarray, int, bool]:
    """Preconditioned conjugate gradients for a symmetric positive definite ``a``, stopped at
    ``||b - a x|| <= tol ||b||`` (the recursively updated residual, as SciPy's ``cg``).

    With ``budget``, CG gives up from its third iteration on once the rate so far,
    ``(min_i ||r_i|| / ||r_0||)^(1/j)``, predicts more than ``budget`` further iterations:
    a preconditioner that slow is not worth finishing with when a new one costs ``budget``.
    (The residual of CG need not fall at every iteration, hence the smallest so far and at
    least three iterations.)

    Parameters
    ----------
    a : (n, n) sparse matrix
    b : (n,) right-hand side
    x0 : (n,) start, or None for zero
    precondition : callable (n,) -> (n,) applying the preconditioner, or None
    tol, maxiter : relative residual and iteration cap
    budget : iterations left worth spending, or None

    Returns
    -------
    x : (n,) the last iterate (not finite if the iteration broke down)
    iterations : int
    converged : bool
    """
    x = np.zeros_like(b) if x0 is None else np.array(x0, float)
    r = b - a @ x
    target = tol * np.linalg.norm(b)
    r0 = best = rn = np.linalg.norm(r)
    if rn <= target:
        return x, 0, True
    z = r if precondition is None else precondition(r)
    p, rz = z.copy(), r @ z
    for j in range(1, maxiter + 1):
        ap = a @ p
        alpha = rz / (p @ ap)
        x += alpha * p
        r -= alpha * ap
        rn = np.linalg.norm(r)
        if not np.isfinite(rn):
            return x, j, False
        if rn <= target:
            return x, j, True
        best = min(best, rn)
        if budget is not None and j >= 3 and (best >= r0 or np.log(target / best) * j / np.log(best / r0) > budget):
            return x, j, False
        z = r if precondition is None else precondition(r)
        rz, rz_old = r @ z, rz
        p = z + (rz / rz_old) * p
    return x, maxiter, False


class LinearSolver:
    """Solves ``A v = b`` for a slowly changing SPD ``A``.

    ``direct`` factors every call; ``pcg`` runs CG preconditioned by the last
    factorization and refactors when a solve needs more CG iterations than the
    average per solve since that factorization, counting the factorization (with
    the CG polish of its own solve) as ``refactor_cost`` iterations (default per
    backend, :data:`REFACTOR_COST`), or when CG needs more than ``refactor_iterations``.
    A factor that fails at its first reuse (the matrix changes faster than one solve
    can follow, as in the first steps from rest on a fine mesh) is not tried again at
    once: the next 1, 2, 4, ... up to :attr:`MAX_SKIP` solves refactor straight away,
    then one tries the previous factor again, so a failed attempt's
    ``refactor_iterations`` are not paid on every solve. CG with an old factor gives up
    as soon as its rate predicts more iterations than a new factor would cost (twice
    ``refactor_cost`` plus the mean polish of recent factors; :func:`pcg`'s ``budget``:
    the rule above counts a factorization low on purpose, as a new factor also speeds the
    solves after it, while ``benchmarks/bench_preconditioner.py`` prices one at 8.6 CG
    iterations on the quick mesh and 11.8 on the desktop mesh), and the new factor's CG
    starts from where it stopped (else from ``guess``): under inputs that jump between
    bounds at every step the matrix changes beyond what an old factor preconditions, and
    a reuse that would run into ``refactor_iterations`` is stopped after a few.
    With ``rotations`` (nodal rotations, (N, 3, 3)) given at each solve, the stored
    factor of ``A_f`` is rotated to the current frame, ``P^-1 = W A_f^-1 W^T`` with
    ``W = R R_f^T`` per node: a corotational ``A = (R K0 R^T)`` changes mostly by
    rotation, so the warped factor stays a good preconditioner under large motion;
    ``sofa_cg`` is plain CG capped at ``cg_max_iterations`` (like SOFA's CGLinearSolver,
    it may stop before reaching ``tol``). ``factor_precision='single'`` keeps the pcg
    factor in float32 (PARDISO only; the simulator passes ``integrator.factor_precision``,
    whose default is single).
    """

    #: the most solves refactored outright after a factor failed at its first reuse
    MAX_SKIP = 8

    def __init__(self, kind: str = "pcg", tol: float = 1e-8, refactor_iterations: int = 25,
                 cg_max_iterations: int = 25, free: np.ndarray | None = None, factorization: str = "auto",
                 refactor_cost: float | None = None, factor_precision: str = "double"):
        self.kind, self.tol = kind, tol
        self.single = factor_precision == "single" and kind == "pcg"
        self.factorization = resolve_factorization(factorization)
        self.refactor_cost = REFACTOR_COST[self.factorization] if refactor_cost is None else float(refactor_cost)
        self.refactor_iterations, self.cg_max_iterations = refactor_iterations, cg_max_iterations
        self.factor = None
        self.free = free
        self._rot_f = None
        self._stale, self._since = False, [0, 0]
        self._skip, self._backoff = 0, 0  # solves left to refactor without trying; the current run length
        self._polish = 2.0  # CG iterations of a new factor's solve, a running mean
        self.stats = SolverStats()

    def _refactor(self, a, rotations=None):
        if self.factorization == "pardiso":
            try:
                if self.factor is None:
                    self.factor = PardisoCholesky(a, single=self.single)
                else:
                    self.factor.refactor(a)
            except NumericalFailure:
                if not self.single:
                    raise
                # float32 lost positive definiteness (an ill-conditioned matrix): double from now on
                self.single, self.factor = False, PardisoCholesky(a)
        else:
            self.factor = factorize(a)
        self._rot_f = rotations
        self.stats.factorizations += 1

    def _preconditioner(self, rotations):
        """``v -> P^-1 v`` of the stored factor, warped to ``rotations`` (N, 3, 3) if given."""
        if rotations is None or self._rot_f is None or self.free is None:
            return self.factor.solve
        w = rotations @ np.transpose(self._rot_f, (0, 2, 1))  # (N, 3, 3)
        n_dof, free, solve = 3 * len(w), self.free, self.factor.solve

        def apply(v):
            t = np.zeros(n_dof)
            t[free] = v
            t = np.einsum("nji,nj->ni", w, t.reshape(-1, 3)).ravel()  # W^T
            s = np.zeros(n_dof)
            s[free] = solve(t[free])
            return np.einsum("nij,nj->ni", w, s.reshape(-1, 3)).ravel()[free]  # W

        return apply

    def solve(self, a: sp.csr_matrix, b: np.ndarray, guess: np.ndarray | None = None,
              rotations: np.ndarray | None = None) -> np.ndarray:
        """``A^-1 b`` (n,) to the relative residual ``tol`` (``sofa_cg``: at most ``cg_max_iterations``).

        Parameters
        ----------
        a : (n, n) CSR matrix
        b : (n,) right-hand side
        guess : (n,) CG's start, or None
        rotations : (N, 3, 3) nodal rotations now, for the warped preconditioner, or None

        Returns
        -------
        (n,) ndarray
        """
        t0 = time.perf_counter()
        self.stats.solves += 1
        nb = np.linalg.norm(b)
        if nb == 0:
            return np.zeros_like(b)
        if self.kind == "direct":
            self._refactor(a)
            x = self.factor.solve(b)
        elif self.kind == "sofa_cg":
            x, _, _ = self._cg(a, b, guess, None, self.cg_max_iterations)
        else:
            x, start = None, guess
            if self.factor is not None and not self._stale and self._skip:
                self._skip -= 1
            elif self.factor is not None and not self._stale:
                x, ok, cost = self._cg(a, b, guess, self._preconditioner(rotations), self.refactor_iterations,
                                       budget=2 * self.refactor_cost + self._polish)
                if not ok:
                    start, x = (x if np.isfinite(x).all() else guess), None
                    if self._since[1] == 1:  # failed at its first reuse: refactor the next solves outright
                        self._backoff = min(2 * self._backoff or 1, self.MAX_SKIP)
                        self._skip = self._backoff
                else:
                    self._backoff = 0
                    # refactor once a solve costs more than the average solve of this factor's cycle
                    # (costs in CG iterations; the cycle's first solve counts its factorization as
                    # refactor_cost): from then on a fresh factor lowers the average. Deterministic.
                    self._record_cg_cost(cost)
            if x is None:
                self._refactor(a, rotations)
                if start is None:
                    start = self.factor.solve(b)
                # CG with the new factor from the best start at hand: it polishes the residual to tol
                # even for an ill-conditioned A (or a float32 factor)
                x, _, polish = self._cg(a, b, start, self.factor.solve, self.refactor_iterations)
                self._start_cycle(polish)
                self._polish += (polish - self._polish) / 4
        res = np.linalg.norm(a @ x - b) / nb
        self.stats.max_relative_residual = max(self.stats.max_relative_residual, float(res))
        self.stats.seconds += time.perf_counter() - t0
        return x

    def _start_cycle(self, polish: int) -> None:
        """A fresh factor: its cycle's first solve cost the factorization plus ``polish`` CG iterations."""
        self._since, self._stale = [self.refactor_cost + polish, 1], False

    def _record_cg_cost(self, cost: int) -> None:
        """A CG solve of ``cost`` iterations; the factor is stale once a solve costs more than the cycle's average."""
        self._since[0] += cost
        self._since[1] += 1
        self._stale = cost * self._since[1] > self._since[0]

    def _cg(self, a, b, start, precondition, maxiter, budget=None):
        """:func:`pcg` at this solver's ``tol``, counted in its stats; (x, converged, iterations)."""
        with np.errstate(all="ignore"):  # a breakdown (NaN, inf) is reported as not converged
            x, iterations, ok = pcg(a, b, start, precondition, self.tol, maxiter, budget)
        self.stats.cg_iterations += iterations
        return x, ok, iterations
