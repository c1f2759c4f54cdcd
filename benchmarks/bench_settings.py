"""What does one setting change in the study's results? A plan run under two sets of overrides.

Runs the plan (default: the quick plan) into one store per side, then prints, side by side:
the trials' outputs (relative difference of the centered outputs, and each side's largest
|z|), every ROM's held-out e_y (mean over test trials, open and closed loop), and every closed
loop's e_r. Artifacts already complete in the stores are reused. The default compares the
Rayleigh damping 0.1/0.1 with eelrom's default 0/0.

    python benchmarks/bench_settings.py [--plan quick] [--store-root bench-settings]
        [--a simulate.integrator.rayleigh_mass=0.1,simulate.integrator.rayleigh_stiffness=0.1] [--b ""]
"""

from __future__ import annotations

import argparse
import os
import time
from pathlib import Path

import numpy as np

from eelrom import stages
from eelrom.config import load_plan
from eelrom.parallel import Executor
from eelrom.stages.mesh_simulate import centered_trial
from eelrom.store import ArtifactStore

DAMPED = "simulate.integrator.rayleigh_mass=0.1,simulate.integrator.rayleigh_stiffness=0.1"


def run_side(plan_name: str, sets: list[str], root: Path):
    plan = load_plan(plan_name, sets)
    store = ArtifactStore(root)
    t0 = time.perf_counter()
    with Executor(plan.execution.executor, plan.execution.workers, quiet=True) as ex:
        stages.run_plan(plan, store, ex, force=False, quiet=True)
    return plan, store, time.perf_counter() - t0


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--plan", default="quick")
    ap.add_argument("--store-root", default="bench-settings")
    ap.add_argument("--a", default=DAMPED, help="comma-separated --set overrides of side A")
    ap.add_argument("--b", default="", help="comma-separated --set overrides of side B (default: none)")
    args = ap.parse_args()
    sides = {}
    for name, spec in (("A", args.a), ("B", args.b)):
        sets = [s for s in spec.split(",") if s]
        sides[name] = (*run_side(args.plan, sets, Path(args.store_root) / name), sets)
    print(f"plan {args.plan}; {os.cpu_count()} cores")
    for name, (_, _, secs, sets) in sides.items():
        print(f"  {name}: {' '.join(sets) or '(defaults)'}  ({secs:.0f} s)")
    (pa, sa, _, _), (pb, sb, _, _) = sides["A"], sides["B"]

    print("\ntrial | rel. diff of outputs A vs B | max |z| A (mm) | max |z| B (mm)")
    for t in pa.simulate.trial_numbers:
        ya = centered_trial(sa.open(stages.trial_job(pa, t).ref), states=False)["outputs"]
        yb = centered_trial(sb.open(stages.trial_job(pb, t).ref), states=False)["outputs"]
        print(f"{t:5d} | {np.linalg.norm(ya - yb) / np.linalg.norm(yb):27.4f} | {np.abs(ya[1::2]).max():14.2f} | "
              f"{np.abs(yb[1::2]).max():14.2f}")

    def ey(plan, store):
        out = {}
        for row in stages.estimation_rows(plan, store):
            out.setdefault((row["method"], row["r"], tuple(row["trials"]), row["law"]), []).append(row["e_y"])
        return {k: float(np.mean(v)) for k, v in out.items()}

    ea, eb = ey(pa, sa), ey(pb, sb)
    print("\nROM (method, r, trials) | law | held-out e_y A | e_y B")
    for k in sorted(ea):
        print(f"{k[0]:6s} r={k[1]:<3d} {str(list(k[2])):12s} | {k[3]:6s} | {ea[k]:14.3f} | {eb.get(k, float('nan')):.3f}")

    def er(plan, store):
        return {(j.config["controller"]["method"], j.config["controller"]["r"], str(j.config["reference"])):
                store.open(j.ref).attrs["e_r"] for j in stages.stage_jobs(plan, "control")["control"]}

    ra, rb = er(pa, sa), er(pb, sb)
    print("\ncontrol run (method, r, reference) | e_r A | e_r B")
    for k in sorted(ra):
        print(f"{k[0]:6s} r={k[1]:<3d} {k[2]} | {ra[k]:.3f} | {rb.get(k, float('nan')):.3f}")


if __name__ == "__main__":
    main()
