"""One whole trial as a pipeline worker runs it: 1000 steps of trial 40 on one thread.

The quick preset's goal is a 1000-step trial in about 20 s. A Dask worker runs with
one BLAS/MKL thread, so this script re-runs itself with MKL_NUM_THREADS=1 (MKL's
thread count is fixed once PARDISO has started). A shared machine's speed drifts through a
day, so the baseline of ``bench_fom.py`` (numpy assembly + ``spsolve``) is timed
over a few steps in the same run as a yardstick of how fast the machine is right now.

    python benchmarks/bench_trial.py [--mesh quick] [--steps 1000] [--mesh-store S] [--against REV]
"""

from __future__ import annotations

import argparse
import os
import platform
import subprocess
import sys
import time

import numpy as np

from bench_fom import against, baseline_step, load_or_build, time_steps
from eelrom.fem.params import Dataset, Integrator
from eelrom.fem.trials import build_simulator, trial_inputs

ONE_THREAD = {"MKL_NUM_THREADS": "1", "OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1"}


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--mesh", default="quick")
    ap.add_argument("--steps", type=int, default=1000)
    ap.add_argument("--baseline-steps", type=int, default=10)
    ap.add_argument("--a-high", type=float, default=None,
                    help="A_H (kPa) of trial 40's inputs (default: 10 on tiny's smooth chambers, else 80, as bench_fom)")
    ap.add_argument("--mesh-store", default=None, help="eelrom store to keep the mesh in between runs")
    ap.add_argument("--against", default=None, metavar="REV",
                    help="also run the trial with the working copy and with git revision REV, each in a child process")
    args = ap.parse_args()
    if any(os.environ.get(k) != v for k, v in ONE_THREAD.items()):
        sys.exit(subprocess.call([sys.executable, *sys.argv], env={**os.environ, **ONE_THREAD}))
    mesh, _ = load_or_build(args.mesh, args.mesh_store)
    a_high = args.a_high or (10.0 if args.mesh == "tiny" else 80.0)
    u = trial_inputs(40, a_high, Dataset(), args.steps + 1, Integrator().dt)
    sim = build_simulator(mesh)
    t0 = time.perf_counter()
    for k in range(args.steps):
        sim.step(u[:, k])
    trial = time.perf_counter() - t0
    ab = against(args.against, args.mesh, args.steps - 1, a_high, args.mesh_store, rounds=1) if args.against else None
    base = build_simulator(mesh)
    base.step(u[:, 0])
    tb = time_steps(lambda k: baseline_step(base, u[:, k + 1]), args.baseline_steps)
    st = sim.solver.stats
    print(f"machine: {platform.machine()}, {os.cpu_count()} cores, one thread, "
          f"python {platform.python_version()}")
    print(f"{args.mesh} ({mesh.n_dof} DOF): {args.steps}-step trial {trial:.1f} s ({1e3 * trial / args.steps:.1f} ms "
          f"per step, {st.factorizations} factorizations, CG {st.cg_iterations / st.solves:.1f} per step); "
          f"baseline {1e3 * np.mean(tb):.1f} ms per step over {args.baseline_steps} steps "
          f"(ratio {np.mean(tb) * args.steps / trial:.1f}x)")
    if ab:
        print(f"steps 2-{args.steps} {ab}")


if __name__ == "__main__":
    main()
