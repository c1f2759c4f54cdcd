"""Replay the MPC QPs of finished closed loops, with eelrom's solver and with other settings.

A control artifact records the observer's estimates and the applied inputs, so its QP
stream (x^_k, the reference window, u_{k-1}) can be solved again without the FEM
plant. Each run is replayed four ways in one process: the current solver, the solver
with dense products ``H v`` and ``H^-1 f``, with ``max_iter`` 30, and without the cold
restart of a warm start that does not converge. It prints the QP seconds, active-set
iterations, cold restarts, DAQP fallbacks and the largest deviation of the first
planned input from the recorded one (the loop's inputs; rounding-level where the solver
changed nothing but speed).

    python benchmarks/bench_loop_qp.py --plan paper-quick --store STORE [--runs 3] [--steps 300] [--method era]
        [--keys KEY,KEY]

The store must hold finished control runs of the plan (e.g. `make reproduce-quick`).
Described in docs/benchmarks.md.
"""

from __future__ import annotations

import argparse
import os
import platform
import time

import numpy as np

from eelrom import stages
from eelrom.config import load_plan
from eelrom.stages.control_runs import control_problem
from eelrom.store import ArtifactStore

VARIANTS = {"eelrom": {}, "dense H, H^-1": {"dense": True}, "max_iter 30": {"max_iter": 30},
            "no cold restart": {"restart": False}}


def replay(problem, factor, xh, u, steps, dense=False, max_iter=None, restart=True):
    """Solve the recorded loop's first ``steps`` QPs with the run's weights factor; (seconds,
    iterations, restarts, fallbacks, max |u_0 - u_recorded|)."""
    mpc = problem.controller(weights_factor=factor).mpc
    if dense:
        mpc.qp.use_dense_products()
    if max_iter is not None:
        mpc.qp.active_set.max_iter = max_iter
    mpc.qp.active_set.restart = restart
    horizon, dev = problem.settings.horizon, 0.0
    t0 = time.perf_counter()
    for k in range(steps):
        u_prev = u[:, k - 1] if k else np.zeros(u.shape[0])
        plan = mpc.solve(xh[:, k], problem.reference[:, k + 1:k + 1 + horizon], u_prev)
        dev = max(dev, float(np.abs(plan[:, 0] - u[:, k]).max()))
    return time.perf_counter() - t0, mpc.qp.iterations, mpc.qp.restarts, mpc.qp.fallbacks, dev


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--plan", default="paper-quick")
    ap.add_argument("--store", default="eelrom-store")
    ap.add_argument("--runs", type=int, default=3, help="finished runs per method")
    ap.add_argument("--steps", type=int, default=300, help="QPs replayed per run")
    ap.add_argument("--method", default="era,dmdc,lopinf")
    ap.add_argument("--keys", default="", help="comma-separated run keys to replay instead (eelrom status -a)")
    args = ap.parse_args()
    print(f"machine: {platform.machine()}, {os.cpu_count()} cores, "
          f"python {platform.python_version()}")
    plan, store = load_plan(args.plan), ArtifactStore(args.store)
    done = [j for j in stages.control_jobs(plan)[2] if store.exists(j.ref)]
    if not done:
        raise SystemExit(f"no finished control run of plan '{plan.name}' in {args.store}")
    keys = set(filter(None, args.keys.split(",")))
    methods = args.method.split(",")
    groups = [[j for j in done if j.ref.key in keys]] if keys else [
        [j for j in done if j.config["controller"]["method"] == m][: args.runs] for m in methods]
    for runs in groups:
        for job in runs:
            art = store.open(job.ref)
            if "inputs" not in art:
                continue  # a run whose ROM gave no controller
            xh, u = art.load("estimates"), art.load("inputs")
            steps = min(args.steps, u.shape[1])
            c = job.config["controller"]
            print(f"{c['method']} r = {c['r']} {c['trials']} on {job.config['reference']}, {steps} QPs "
                  f"(the run's loop took {art.meta['loop_seconds']:.0f} s):", flush=True)
            problem = control_problem(store, job)
            base = None
            for name, opts in VARIANTS.items():
                secs, iters, restarts, falls, dev = replay(problem, float(art.attrs.get("weights_factor", 1.0)), xh, u, steps,
                                                     **opts)
                base = base or secs
                print(f"    {name:15s} {secs:7.2f} s ({secs / base:4.2f}x eelrom), {iters} iterations, "
                      f"{restarts} cold restarts, {falls} DAQP fallbacks, max |u_0 - recorded| {dev:.1e}", flush=True)


if __name__ == "__main__":
    main()
