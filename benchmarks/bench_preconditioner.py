"""How fast the time step's preconditioner goes stale: CG iterations against the factor's age.

The step's CG is preconditioned by the Cholesky factor of an earlier step's matrix ``A_f``,
rotated to the current nodal frames; it is refactored once a solve costs more than the
average since the last factorization. This script integrates trial 40 to ``--steps``,
factors that step's matrix (the default precision) and then, for each later step (the lag),
counts the CG iterations the same solve takes to the default tolerance, from the default
initial guess:

    fresh       a factor of this step's own matrix
    warped      the lag-old factor rotated to the current frames (eelrom's preconditioner)
    unwarped    the lag-old factor as it is

with ``|A - A_f| / |A|`` (Frobenius) and the initial guess's relative residual. The last
line prints what a factorization costs in CG iterations on this machine at this thread
count, the exchange rate of the refactoring rule.

With ``--amg`` a column ``amg`` counts the CG iterations with pyamg's smoothed-aggregation
multigrid (the six rigid-body modes of the factored step's positions as near-null space,
block Gauss-Seidel smoothing, SuperLU on the coarsest level) built once for ``A_f``, as the
factor is, and a last line gives its set-up and the time of one CG iteration with it.

    python benchmarks/bench_preconditioner.py [--mesh quick] [--steps 100] [--lags 10] [--mesh-store S] [--amg]
"""

from __future__ import annotations

import argparse
import os
import platform
import time

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from bench_fom import load_or_build
from eelrom.fem.linear_solve import LinearSolver
from eelrom.fem.params import Dataset, Integrator
from eelrom.fem.trials import build_simulator, trial_inputs


def step_system(sim, u):
    """The matrix, right-hand side, CG start and nodal rotations of the simulator's next step
    (its first linearized solve, as ``Simulator._advance``)."""
    m, s, c = sim.model, sim.state, sim.integrator
    h = c.dt
    f_int, k = m.force_and_tangent(s.x)
    f = (f_int + sim.external_force(s.x, u))[m.free]
    lhs = sp.csr_matrix((k.data * (h * c.rayleigh_stiffness + h * h), k.indices, k.indptr), shape=k.shape)
    lhs.data[m.assembler.diagonal_slots] += (1 + h * c.rayleigh_mass) * sim.mass_free
    rhs = sim.mass_free * s.v[m.free] + h * f
    return lhs, rhs, sim._initial_guess(lhs, rhs, s.v[m.free]), m.nodal_rotations(s.x)


def factored(sim, a, rotations=None) -> LinearSolver:
    """A solver of the integrator's settings holding the factor of ``a`` (taken at ``rotations``)."""
    c = sim.integrator
    solver = LinearSolver(tol=c.tol, free=sim.model.free, factorization=c.factorization,
                          factor_precision=c.factor_precision)
    solver._refactor(a, rotations)
    return solver


def amg_iterations(sim, m_op, lhs, rhs, guess) -> int:
    """CG iterations to the integrator's tolerance preconditioned by ``m_op``; -1 if CG fails in 500."""
    count = [0]
    _, info = spla.cg(lhs, rhs, x0=guess, rtol=sim.integrator.tol, atol=0.0, maxiter=500, M=m_op,
                      callback=lambda _: count.__setitem__(0, count[0] + 1))
    return count[0] if info == 0 else -1


def iterations(solver, lhs, rhs, guess, rot) -> int:
    """CG iterations to the tolerance with ``solver``'s factor, rotated to ``rot`` (None: as it is); -1 if CG fails."""
    _, ok, count = solver._cg(lhs, rhs, guess, solver._preconditioner(rot), 500)
    return count if ok else -1


def rigid_body_modes(x: np.ndarray, free: np.ndarray) -> np.ndarray:
    """Translations and infinitesimal rotations (about the centroid) of positions ``x`` (3N,) on the free DOFs, (n, 6)."""
    p = x.reshape(-1, 3)
    d = p - p.mean(axis=0)
    modes = np.zeros((p.size, 6))
    for i in range(3):
        modes[i::3, i] = 1.0
    modes[0::3, 3], modes[1::3, 3] = -d[:, 1], d[:, 0]
    modes[1::3, 4], modes[2::3, 4] = -d[:, 2], d[:, 1]
    modes[0::3, 5], modes[2::3, 5] = d[:, 2], -d[:, 0]
    return modes[free]


def amg_preconditioner(a, modes):
    """pyamg smoothed aggregation of ``a`` with near-null space ``modes``; (LinearOperator, levels, seconds)."""
    import pyamg

    t0 = time.perf_counter()
    smoother = ("block_gauss_seidel", {"sweep": "symmetric", "blocksize": 3})
    ml = pyamg.smoothed_aggregation_solver(a.tobsr(blocksize=(3, 3)), B=modes, symmetry="symmetric",
                                           strength=("symmetric", {"theta": 0.0}), presmoother=smoother,
                                           postsmoother=smoother, coarse_solver="splu", max_coarse=1000)
    op = ml.aspreconditioner(cycle="V")
    op.matvec(np.zeros(a.shape[0]))  # the coarse factorization happens at the first cycle
    return op, len(ml.levels), time.perf_counter() - t0


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--mesh", default="quick")
    ap.add_argument("--steps", type=int, default=100, help="steps of trial 40 before the factored one")
    ap.add_argument("--lags", type=int, default=10)
    ap.add_argument("--a-high", type=float, default=None, help="A_H (kPa) of trial 40 (default: 10 on tiny, else 80)")
    ap.add_argument("--mesh-store", default=None, help="eelrom store to keep the mesh in between runs")
    ap.add_argument("--amg", action="store_true", help="also pyamg smoothed aggregation as the preconditioner")
    args = ap.parse_args()
    mesh, _ = load_or_build(args.mesh, args.mesh_store)
    a_high = args.a_high or (10.0 if args.mesh == "tiny" else 80.0)
    integ = Integrator()
    u = trial_inputs(40, a_high, Dataset(), args.steps + args.lags + 1, integ.dt)
    sim = build_simulator(mesh, integrator=integ)
    for k in range(args.steps):
        sim.step(u[:, k])
    lhs_f, _, _, rot_f = step_system(sim, u[:, args.steps])
    old = factored(sim, lhs_f, rot_f)  # factored once, used at every lag
    if args.amg:
        amg, levels, t_amg = amg_preconditioner(lhs_f, rigid_body_modes(sim.state.x, sim.model.free))
    print(f"machine: {platform.machine()}, {os.cpu_count()} cores, python {platform.python_version()}; {args.mesh} "
          f"({mesh.n_dof} DOF), trial 40 at A_H = {a_high:g} kPa, factored at step {args.steps} "
          f"({integ.factorization}, {integ.factor_precision}), tol {integ.tol:g}")
    print("lag | fresh | warped | unwarped | |A - A_f|/|A| | guess residual" + (" | amg" if args.amg else ""))
    for lag in range(1, args.lags + 1):
        sim.step(u[:, args.steps + lag - 1])
        lhs, rhs, guess, rot = step_system(sim, u[:, args.steps + lag])
        counts = [iterations(factored(sim, lhs), lhs, rhs, guess, None), iterations(old, lhs, rhs, guess, rot),
                  iterations(old, lhs, rhs, guess, None)]
        change = spla.norm(lhs - lhs_f) / spla.norm(lhs)
        r0 = np.linalg.norm(rhs - lhs @ guess) / np.linalg.norm(rhs)
        amg_col = f" | {amg_iterations(sim, amg, lhs, rhs, guess):3d}" if args.amg else ""
        print(f"{lag:3d} | {counts[0]:5d} | {counts[1]:6d} | {counts[2]:8d} | {change:13.2e} | {r0:14.1e}{amg_col}",
              flush=True)
    solver = factored(sim, lhs)
    t0 = time.perf_counter()
    for _ in range(3):
        solver._refactor(lhs)
    t_fact = (time.perf_counter() - t0) / 3
    precondition = solver._preconditioner(None)
    t0 = time.perf_counter()
    for _ in range(10):
        precondition(lhs @ rhs)
    t_iter = (time.perf_counter() - t0) / 10
    size = ""
    if hasattr(solver.factor, "factor_size"):  # PARDISO's own count of the factor
        nnz, mflop = solver.factor.factor_size
        size = f" ({nnz / 1e6:.2f}M nonzeros in the factor, {mflop / 1e3:.2f} Gflop: {mflop / 1e3 / t_fact:.1f} Gflop/s)"
    print(f"a factorization {1e3 * t_fact:.0f} ms{size}, a CG iteration (product and preconditioner) {1e3 * t_iter:.1f} ms: "
          f"a factorization costs {t_fact / t_iter:.1f} iterations (the refactoring rule counts "
          f"{solver.refactor_cost:g}); MKL threads: {os.environ.get('MKL_NUM_THREADS', 'default')}")
    if args.amg:
        t0 = time.perf_counter()
        for _ in range(10):
            amg.matvec(lhs @ rhs)
        t_cycle = (time.perf_counter() - t0) / 10
        print(f"pyamg smoothed aggregation: {levels} levels, set-up {t_amg:.2f} s ({t_amg / t_iter:.0f} factor-CG "
              f"iterations), a CG iteration (product and V-cycle) {1e3 * t_cycle:.1f} ms")


if __name__ == "__main__":
    main()
