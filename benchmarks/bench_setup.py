"""What a pipeline worker repeats from job to job, with and without what a process remembers.

Two things eelrom keeps for the life of a process: where MKL is (pypardiso otherwise
searches the Python environment for it at every solver it makes, and the statics make a
new solver at every factorization) and the observer gains it has placed (a plan's closed
loops use each ROM many times). The same work is timed both ways in one process:

1. a new PARDISO solver object, with the library's name remembered and searched for;
2. the first static solve of the calibration (1 kPa on segment 1, from rest) on a mesh
   above ``GeneralLU.SUPERLU_MAX`` unknowns, where each factorization is a new PARDISO LU;
3. with ``--plan`` and ``--store``: the observer gain of every distinct controller ROM of
   the plan's control runs, placed and remembered, and what that comes to over the runs.

    python benchmarks/bench_setup.py [--mesh desktop] [--mesh-store S] [--plan paper-quick --store S]

Described in docs/benchmarks.md.
"""

from __future__ import annotations

import argparse
import os
import platform
import time
from collections import Counter

import numpy as np

from bench_fom import load_or_build
from eelrom.fem import linear_solve


def searching_solver(mtype: int):
    """``pardiso_solver`` as if no process remembered MKL's name: pypardiso searches every time."""
    import pypardiso

    os.environ.pop("PYPARDISO_MKL_RT", None)
    return pypardiso.PyPardisoSolver(mtype=mtype)


def solver_seconds(make, n: int = 3) -> float:
    t0 = time.perf_counter()
    for _ in range(n):
        make(11)
    return (time.perf_counter() - t0) / n


def static_solve(mesh, searching: bool) -> tuple[float, int]:
    """Seconds and factorizations of the calibration's first static solve."""
    from eelrom.fem.trials import build_simulator

    made = [0]
    real = linear_solve.pardiso_solver
    base = searching_solver if searching else real

    def counting(mtype):
        made[0] += mtype == 11
        return base(mtype)

    linear_solve.pardiso_solver = counting
    try:
        sim = build_simulator(mesh)
        u = np.zeros(mesh.n_inputs)
        u[0], u[1] = 1.0, -1.0
        t0 = time.perf_counter()
        sim.static_solve(u, tol=1e-6)
        return time.perf_counter() - t0, made[0]
    finally:
        linear_solve.pardiso_solver = real


def observer_gains(plan_name: str, store_root: str) -> None:
    from eelrom import stages
    from eelrom.config import load_plan
    from eelrom.estimation import default_poles, luenberger_gain, observer
    from eelrom.stages.train_estimate import load_rom
    from eelrom.store import ArtifactStore

    plan, store = load_plan(plan_name), ArtifactStore(store_root)
    runs = stages.control_jobs(plan)[2]
    refs = {j.upstream["rom"].key: j.upstream["rom"] for j in runs}
    uses = Counter((j.upstream["rom"].key, tuple(j.config["mpc"]["poles"])) for j in runs)
    placed, remembered = [], []
    for (key, poles), n in uses.items():
        rom = load_rom(store.open(refs[key]))
        p = default_poles(rom.r, *poles)
        observer._GAINS.clear()
        t0 = time.perf_counter()
        luenberger_gain(rom, p)
        t1 = time.perf_counter()
        luenberger_gain(rom, p)
        placed.append((t1 - t0, n))
        remembered.append(time.perf_counter() - t1)
    before = sum(s * n for s, n in placed)
    after = sum(s * min(n, 2) for s, n in placed)  # at worst, each of two workers places each gain once
    print(f"plan {plan.name}: {len(runs)} control runs, {len(uses)} distinct controller ROMs; placing a gain "
          f"{np.mean([s for s, _ in placed]):.2f} s mean, {max(s for s, _ in placed):.2f} s at most; remembered "
          f"{1e3 * np.mean(remembered):.2f} ms; the runs' gains: {before / 60:.1f} min of worker time placed every "
          f"run, at most {after / 60:.1f} min remembered by two workers")


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--mesh", default="desktop", help="a mesh preset above GeneralLU.SUPERLU_MAX unknowns")
    ap.add_argument("--mesh-store", default=None)
    ap.add_argument("--plan", default=None)
    ap.add_argument("--store", default=None)
    args = ap.parse_args()
    print(f"machine: {platform.machine()}, {os.cpu_count()} cores, python {platform.python_version()}")
    if linear_solve.pardiso_available():
        linear_solve.pardiso_solver(11)
        search, named = solver_seconds(searching_solver), solver_seconds(linear_solve.pardiso_solver)
        print(f"a new PARDISO solver: {1e3 * search:.0f} ms searching for MKL, {1e3 * named:.2f} ms with its "
              f"name remembered")
        mesh, _ = load_or_build(args.mesh, args.mesh_store)
        if mesh.n_dof <= linear_solve.GeneralLU.SUPERLU_MAX:
            print(f"{args.mesh}: the statics factor with SuperLU at this size; no PARDISO LU to time")
        else:
            (t_search, n_search), (t_named, n_named) = static_solve(mesh, True), static_solve(mesh, False)
            print(f"{args.mesh} ({mesh.n_dof} DOF), first calibration solve: {t_search:.1f} s searching "
                  f"({n_search} factorizations), {t_named:.1f} s remembered ({n_named}): "
                  f"{t_search / t_named:.2f}x")
    else:
        print("pypardiso is not installed: no MKL to look for")
    if args.plan and args.store:
        observer_gains(args.plan, args.store)


if __name__ == "__main__":
    main()
