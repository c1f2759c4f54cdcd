"""How accurate must the FEM's linear solves be? The study's results under looser solver settings.

eelrom solves each step's linear system to a relative residual of 1e-8 (`strict`, the default);
the study's SOFA scene ran CG capped at 250 iterations with tolerance 1e-4. This runs the plan
(default: the quick plan) under each setting into its own store, and prints against the strict
run: the trials' outputs (largest relative difference), every reported e_y (held-out, per ROM and
estimation law) and e_r (per closed loop), and the trials' simulation time. A setting passes when
it moves no e_y or e_r by more than 1% of its value or 0.005, whichever is larger (the rule for
choosing a default). Artifacts already complete in the stores are reused.

    python benchmarks/bench_accuracy.py [--plan quick] [--store-root bench-accuracy] [--settings a,b,...]
"""

from __future__ import annotations

import argparse
import os
import platform
from pathlib import Path

import numpy as np
from bench_settings import run_side  # this folder is on sys.path when a script in it runs

from eelrom import stages
from eelrom.stages.testbench import centered_trial

INTEG = "simulate.integrator."
SETTINGS = {
    "strict": [],
    "tol-1e-6": [f"{INTEG}tol=1e-6"],
    "tol-1e-5": [f"{INTEG}tol=1e-5"],
    "tol-1e-4": [f"{INTEG}tol=1e-4"],
    "sofa-cg": [f"{INTEG}linear_solver=sofa_cg", f"{INTEG}cg_max_iterations=250", f"{INTEG}tol=1e-4"],
    "double-factor": [f"{INTEG}factor_precision=double"],
    "refactor-50": [f"{INTEG}refactor_iterations=50"],
}
REL, ABS = 0.01, 0.005


def e_y(plan, store) -> dict:
    out: dict = {}
    for row in stages.estimation_rows(plan, store):
        out.setdefault((row["method"], row["r"], tuple(row["trials"]), row["law"]), []).append(row["e_y"])
    return {k: float(np.mean(v)) for k, v in out.items()}


def e_r(plan, store) -> dict:
    return {(j.config["controller"]["method"], j.config["controller"]["r"], str(j.config["reference"])):
            float(store.open(j.ref).attrs["e_r"]) for j in stages.stage_jobs(plan, "control")["control"]}


def worst(a: dict, b: dict) -> tuple[float, int, str]:
    """(largest |a - b| / allowance, how many exceed it, which) over the keys of b."""
    ratio, bad, which = 0.0, 0, ""
    for k, vb in b.items():
        va = a.get(k, np.nan)
        if not (np.isfinite(va) and np.isfinite(vb)):
            same = (np.isnan(va) and np.isnan(vb)) or va == vb
            rk = 0.0 if same else np.inf
        else:
            rk = abs(va - vb) / max(REL * abs(vb), ABS)
        bad += rk > 1
        if rk > ratio:
            ratio, which = rk, f"{k[0]} r={k[1]}"
    return ratio, bad, which


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--plan", default="quick")
    ap.add_argument("--store-root", default="bench-accuracy")
    ap.add_argument("--settings", default=",".join(SETTINGS))
    args = ap.parse_args()
    names = args.settings.split(",")
    if names[0] != "strict":
        names = ["strict", *[n for n in names if n != "strict"]]
    results = {}
    for name in names:
        plan, store, secs = run_side(args.plan, SETTINGS[name], Path(args.store_root) / name)
        sim = sum(store.open(j.ref).attrs["meta"]["simulate_seconds"] for j in stages.simulate_jobs(plan))
        results[name] = (plan, store, sim)
        print(f"{name}: plan run in {secs:.0f} s", flush=True)
    print(f"\nplan {args.plan}; {platform.machine()}, {os.cpu_count()} cores; allowance per value: "
          f"max({REL:g} x value, {ABS:g})")
    ps, ss, sim_s = results["strict"]
    ref_y, ref_r = e_y(ps, ss), e_r(ps, ss)
    print(f"{'setting':14s} | {'outputs rel. diff':>17s} | {'e_y worst/allow (n over)':>32s} | "
          f"{'e_r worst/allow (n over)':>32s} | {'trial s':>7s} | verdict")
    passing = []
    for name in names:
        plan, store, sim = results[name]
        diff = max(np.linalg.norm(ya - yb) / np.linalg.norm(yb) for ya, yb in (
            (centered_trial(store.open(stages.trial_job(plan, t).ref), states=False)["outputs"],
             centered_trial(ss.open(stages.trial_job(ps, t).ref), states=False)["outputs"])
            for t in plan.simulate.trial_numbers))
        wy, ny, cy = worst(e_y(plan, store), ref_y)
        wr, nr, cr = worst(e_r(plan, store), ref_r)
        ok = ny == 0 and nr == 0
        passing += [name] if ok else []
        print(f"{name:14s} | {diff:17.2e} | {wy:8.3f} ({ny:2d}) {cy:18s} | {wr:8.3f} ({nr:2d}) {cr:18s} | "
              f"{sim:7.0f} | {'pass' if ok else 'FAIL'}")
    loosest = min(passing, key=lambda n: results[n][2])
    print(f"\nfastest setting that passes: {loosest} ({SETTINGS[loosest] or 'the defaults'}), trials in "
          f"{results[loosest][2]:.0f} s against {sim_s:.0f} s strict")


if __name__ == "__main__":
    main()
