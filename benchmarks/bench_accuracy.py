"""How accurate must the FEM's linear solves be? The study's results under looser solver settings.

eelrom solves each step's linear system to a relative residual of 1e-8 (`strict`, the default);
the study's SOFA scene ran CG capped at 250 iterations with tolerance 1e-4. This runs the plan
(default: the quick plan) under each setting into its own store, and prints against the strict
run: the trials' outputs (largest relative difference), every reported e_y (held-out, per ROM and
estimation law) and e_r (per closed loop), and the trials' simulation time. A setting passes when
it moves no e_y or e_r by more than 1% of its value or 0.005, whichever is larger (the rule for
choosing a default). With `tol-1e-10` among the settings, a value that the strict run itself
does not resolve (strict and 1e-10 differ by more than its allowance: an unstable ROM, one
fitted to round-off) is listed, and its allowance widens to that difference, since no
tolerance at or above 1e-8 holds it closer. Artifacts already complete in the stores are reused.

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
from eelrom.stages.mesh_simulate import centered_trial

INTEG = "simulate.integrator."
SETTINGS = {
    "strict": [],
    "tol-1e-10": [f"{INTEG}tol=1e-10"],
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


def moved(va: float, vb: float, floor: float = 0.0) -> float:
    """|va - vb| over vb's allowance, widened to ``floor`` (inf where only one of them is finite)."""
    if not (np.isfinite(va) and np.isfinite(vb)):
        return 0.0 if (np.isnan(va) and np.isnan(vb)) or va == vb else np.inf
    return abs(va - vb) / max(REL * abs(vb), ABS, floor)


def worst(a: dict, b: dict, floor: dict | None = None) -> tuple[float, int, str]:
    """(largest |a - b| / allowance, how many exceed it, which) over the keys of b; ``floor``
    widens a key's allowance."""
    ratio, bad, which = 0.0, 0, ""
    for k, vb in b.items():
        rk = moved(a.get(k, np.nan), vb, (floor or {}).get(k, 0.0))
        bad += rk > 1
        if rk > ratio:
            ratio, which = rk, f"{k[0]} r={k[1]}"
    return ratio, bad, which


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--plan", default="quick")
    ap.add_argument("--store-root", default="bench-accuracy")
    ap.add_argument("--settings", default=",".join(SETTINGS))
    ap.add_argument("--mesh", default=None, help="mesh building block in place of the plan's (e.g. mesh/desktop)")
    args = ap.parse_args()
    names = args.settings.split(",")
    if names[0] != "strict":
        names = ["strict", *[n for n in names if n != "strict"]]
    results = {}
    for name in names:
        sets = SETTINGS[name] + ([f"mesh.base={args.mesh}"] if args.mesh else [])
        plan, store, secs = run_side(args.plan, sets, Path(args.store_root) / name)
        sim = sum(store.open(j.ref).attrs["meta"]["simulate_seconds"] for j in stages.simulate_jobs(plan))
        results[name] = (plan, store, sim)
        print(f"{name}: plan run in {secs:.0f} s", flush=True)
    print(f"\nplan {args.plan}; {platform.machine()}, {os.cpu_count()} cores; allowance per value: "
          f"max({REL:g} x value, {ABS:g})")
    ps, ss, sim_s = results["strict"]
    ref_y, ref_r = e_y(ps, ss), e_r(ps, ss)
    floor_y: dict = {}
    floor_r: dict = {}
    if "tol-1e-10" in results:  # values the strict run does not resolve
        pc, sc, _ = results["tol-1e-10"]
        for what, ref, conv, floor in (("e_y", ref_y, e_y(pc, sc), floor_y), ("e_r", ref_r, e_r(pc, sc), floor_r)):
            for k in sorted(ref, key=str):
                if moved(ref[k], conv.get(k, np.nan)) > 1:
                    floor[k] = abs(ref[k] - conv[k])
                    print(f"not resolved at 1e-8, allowance widened: {what} {k[0]} r={k[1]} "
                          f"{' '.join(str(list(x) if isinstance(x, tuple) else x) for x in k[2:])}: "
                          f"strict {ref[k]:.4g}, 1e-10 {conv[k]:.4g}")
    print(f"{'setting':14s} | {'outputs rel. diff':>17s} | {'e_y worst/allow (n over)':>32s} | "
          f"{'e_r worst/allow (n over)':>32s} | {'trial s':>7s} | verdict")
    passing = []
    for name in names:
        plan, store, sim = results[name]
        diff = max(np.linalg.norm(ya - yb) / np.linalg.norm(yb) for ya, yb in (
            (centered_trial(store.open(stages.trial_job(plan, t).ref), states=False)["outputs"],
             centered_trial(ss.open(stages.trial_job(ps, t).ref), states=False)["outputs"])
            for t in plan.simulate.trial_numbers))
        strict_side = name in ("strict", "tol-1e-10")  # the reference and the resolution check
        wy, ny, cy = worst(e_y(plan, store), ref_y, None if strict_side else floor_y)
        wr, nr, cr = worst(e_r(plan, store), ref_r, None if strict_side else floor_r)
        ok = ny == 0 and nr == 0
        passing += [name] if ok and name != "tol-1e-10" else []
        print(f"{name:14s} | {diff:17.2e} | {wy:8.3f} ({ny:2d}) {cy:18s} | {wr:8.3f} ({nr:2d}) {cr:18s} | "
              f"{sim:7.0f} | {'resolution' if name == 'tol-1e-10' else 'pass' if ok else 'FAIL'}")
    loosest = min(passing, key=lambda n: results[n][2])
    print(f"\nfastest setting that passes: {loosest} ({SETTINGS[loosest] or 'the defaults'}), trials in "
          f"{results[loosest][2]:.0f} s against {sim_s:.0f} s strict")


if __name__ == "__main__":
    main()
