"""The FEM plant of finished closed loops, stepped again under each loop's recorded inputs.

A control artifact records the inputs its MPC applied, so the plant's half of a loop can be
run again without the controller: the run's mesh, material and integrator from the store,
its inputs step by step. Loops differ far more than trials in what they ask of the linear
solver: a controller whose inputs jump between their bounds at every step moves the body
further in one step than an old factor preconditions, while a smooth one lets a factor
serve for many steps. By default the script takes, among the plan's finished loops, the
one whose plant ran the most CG iterations per step and the one that ran the fewest.

Each loop runs on one thread, as in a pipeline worker, in a child process with the working copy, and with ``--against REV`` also with git
revision REV, alternating (``bench_fom.run_in_tree``; the first step untimed). It prints ms
per step, factorizations and CG iterations per step, and the ratio of the two trees.

    python benchmarks/bench_loop_plant.py --plan paper-quick --store STORE [--steps 300]
        [--keys KEY,KEY] [--against REV] [--rounds 1]

Described in docs/benchmarks.md.
"""

from __future__ import annotations

import argparse
import os
import platform
import subprocess
import sys

import numpy as np

from bench_fom import run_in_tree
from bench_trial import ONE_THREAD
from eelrom import stages
from eelrom.config import load_plan
from eelrom.store import ArtifactStore

LOOP_STEPS = """
import json, sys, time
import eelrom
assert eelrom.__file__.startswith(sys.argv[1]), eelrom.__file__
from eelrom.fem.trials import build_simulator
from eelrom.stages.control_runs import dataset_sim_config
from eelrom.stages.mesh_simulate import load_mesh
from eelrom.store import ArtifactRef, ArtifactStore
store, key, steps = ArtifactStore(sys.argv[2]), sys.argv[3], int(sys.argv[4])
run = store.open(ArtifactRef("control", key))
up = run.attrs["upstream"]
cfg = dataset_sim_config(store.open(ArtifactRef("simulate", up["dataset"])))
mesh = load_mesh(store.open(ArtifactRef("mesh", up["mesh"])))
u = run.load("inputs")
sim = build_simulator(mesh, cfg.material.params(), cfg.integrator.params())
sim.step(u[:, 0])
t0 = time.perf_counter()
for k in range(1, steps + 1):
    sim.step(u[:, k])
st = sim.solver.stats
print(json.dumps({"ms": 1e3 * (time.perf_counter() - t0) / steps, "factorizations": st.factorizations,
                  "cg_per_step": st.cg_iterations / st.solves}))
"""


def solver_work(art) -> tuple[float, float]:
    """Factorizations and CG iterations per solve of a finished loop's plant, from its meta."""
    p = art.meta["plant_solver"]
    return p["factorizations"] / p["solves"], p["cg_iterations"] / p["solves"]


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--plan", default="paper-quick")
    ap.add_argument("--store", default="eelrom-store")
    ap.add_argument("--steps", type=int, default=300, help="steps per loop after the first (at most the run's)")
    ap.add_argument("--keys", default="", help="comma-separated control run keys instead (eelrom status -a)")
    ap.add_argument("--against", default=None, metavar="REV", help="also run each loop with git revision REV")
    ap.add_argument("--rounds", type=int, default=1, help="alternating rounds per tree")
    args = ap.parse_args()
    if any(os.environ.get(k) != v for k, v in ONE_THREAD.items()):  # one thread, as a pipeline worker
        sys.exit(subprocess.call([sys.executable, *sys.argv], env={**os.environ, **ONE_THREAD}))
    plan, store = load_plan(args.plan), ArtifactStore(args.store)
    done = [j for j in stages.control_jobs(plan)[2] if store.exists(j.ref)]
    runs = [(j, a) for j in done if "inputs" in (a := store.open(j.ref)) and "plant_solver" in a.meta]
    if not runs:
        raise SystemExit(f"no finished closed loop of plan '{plan.name}' in {args.store}")
    keys = list(filter(None, args.keys.split(",")))
    if keys:
        runs = [r for r in runs if r[0].ref.key in keys]
    else:
        runs.sort(key=lambda r: solver_work(r[1])[1])
        runs = [runs[-1], runs[0]] if len(runs) > 1 else runs
    print(f"machine: {platform.machine()}, {os.cpu_count()} cores, one thread, python {platform.python_version()}")
    trees = [None] + ([args.against] if args.against else [])
    for job, art in runs:
        steps = min(args.steps, art.load("inputs").shape[1] - 1)
        c = job.config["controller"]
        rate, cg = solver_work(art)
        print(f"{c['method']} r = {c['r']} {c['trials']} on {job.config['reference']} ({job.ref.key}); in the "
              f"run its plant refactored at {rate:.0%} of its steps, CG {cg:.1f} per step; steps 2-{steps + 1}:",
              flush=True)
        results = {t: [] for t in trees}
        for _ in range(args.rounds):
            for t in trees:
                results[t].append(run_in_tree(t, LOOP_STEPS, [os.path.abspath(args.store), job.ref.key, str(steps)]))
        for t, res in results.items():
            print(f"    {t or 'now':10s} " + ", ".join(f"{r['ms']:.1f}" for r in res) + f" ms per step "
                  f"({res[0]['factorizations']} factorizations, CG {res[0]['cg_per_step']:.1f} per step)", flush=True)
        if args.against:
            now, old = (np.mean([r["ms"] for r in results[t]]) for t in trees)
            print(f"    -> the working copy {old / now:.2f}x the speed of {args.against}", flush=True)


if __name__ == "__main__":
    main()
