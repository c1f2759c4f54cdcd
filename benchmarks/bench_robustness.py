"""How the controller's defaults are chosen: candidates on a tuning set, never on the report set.

Each candidate is a set of control settings (``--set`` values). Every candidate drives the chosen
controllers (by default LOpInf r = 18 on trials 40, 17, 36), designed on the nominal model, on the
tuning set: the feasible references of trials 13, 20 and 37 (0.5, 1.5 and 0.3 Hz; neither
training nor control test trials) against the robots of ``configs/plants/tuning.yaml``, whose
sizes differ from the robustness experiment's. The script prints e_r per robot, and the mean and
the worst per candidate; the first candidate is the study's controller, the baseline. The
robustness experiment (``eelrom run robustness``) then reports the chosen default on the test
references and other robots.

Runs go through the pipeline into a store, so a second call reuses them.

    python benchmarks/bench_robustness.py [--store DIR] [--controllers lopinf:18:40,17,36]
        [--candidates study,kalman-periodic] [--workers 2]
    python benchmarks/bench_robustness.py --report [--store DIR]   # the report set: eelrom run robustness first

Described in docs/design.md, "Controllers for the robot as built".
"""

from __future__ import annotations

import argparse
import os
import platform
import time

import numpy as np

from eelrom import stages
from eelrom.config import load_plan
from eelrom.parallel import Executor
from eelrom.store import ArtifactStore

TUNING_TRIALS = [13, 20, 37]
PREDICTOR = ["control.observer_timing=predictor"]  # the estimate of step k from outputs up to k - 1
STUDY = ["control.observer=luenberger", "control.weights=study", "control.disturbance_gain=0.0",
         "control.disturbance_model=constant", "control.max_spectral_radius=null", "control.back_off=false",
         "control.guard_window=0", "control.guard_start_factor=1", "control.check_threshold=null"]
CANDIDATES = {name: PREDICTOR + settings for name, settings in {
    "study": STUDY,
    "luenberger+constant-0.3": ["control.observer=luenberger", "control.disturbance_gain=0.3"],
    "luenberger+constant-0.5": ["control.observer=luenberger", "control.disturbance_gain=0.5"],
    "kalman-constant": ["control.observer=kalman", "control.disturbance_model=constant"],
    "kalman-periodic-0.03": ["control.observer=kalman", "control.disturbance_model=periodic",
                             "control.kalman.disturbance_noise=0.03"],
    "kalman-periodic": ["control.observer=kalman", "control.disturbance_model=periodic"],
    "kalman-periodic-0.3": ["control.observer=kalman", "control.disturbance_model=periodic",
                            "control.kalman.disturbance_noise=0.3"],
    "kalman-periodic-input-0.1": ["control.observer=kalman", "control.disturbance_model=periodic",
                                  "control.kalman.input_noise=0.1"],
    "guard-start-1": ["control.guard_start_factor=1", "control.check_threshold=null"],
    "guard-start-10": ["control.guard_start_factor=10", "control.check_threshold=null"],
    "guard-start-100": ["control.guard_start_factor=100", "control.check_threshold=null"],
    "guard-start-auto": ["control.guard_start_factor=auto", "control.check_threshold=null"],
    "predictor": [],  # guard-start-auto and the check before deployment (control.check_threshold)
}.items()}
CANDIDATES["defaults"] = []  # the same with the estimate of step k from outputs up to k (Kalman filter)


def tuning_plan(controllers: str, candidate: list[str]):
    """The quick plan on the tuning set with one candidate's settings."""
    specs = ", ".join(f"{{method: {m}, r: {r}, trials: [{t}]}}" for m, r, t in
                      (c.split(":") for c in controllers.split(";")))
    return load_plan(None, [f"simulate.run_trials=[40,17,36,{','.join(map(str, TUNING_TRIALS))}]",
                            f"control.feasible_trials={TUNING_TRIALS}", "control.plants=tuning",
                            f"control.controllers=[{specs}]", *candidate])


FITS: dict[str, float] = {}  # controller: the training e_y its runs record (what guard_start_factor: auto reads)
CHECKS: dict[str, tuple] = {}  # controller: its check's e_r and whether that held it at zero input


def rows(plan, store: ArtifactStore, candidate: str, experiment: str | None = None) -> list[tuple]:
    """(controller, candidate, robot, {reference trial: e_r}) of the plan's complete feasible runs."""
    out: dict[tuple, dict] = {}
    jobs = stages.stage_jobs(plan, "control")["control"] if experiment is None else \
        dict(stages.control_experiments(plan))[experiment]
    for job in jobs:
        if job.config["reference"]["kind"] != "feasible" or not store.exists(job.ref):
            continue
        c = job.config["controller"]
        robot = job.config.get("plant", {}).get("name", "nominal")
        attrs = store.open(job.ref).attrs
        out.setdefault((f"{c['method']} r={c['r']}", candidate, robot), {})[job.config["reference"]["trial"]] = \
            float(attrs["e_r"])
        if attrs.get("training_e_y") is not None:
            FITS[f"{c['method']} r={c['r']}"] = float(attrs["training_e_y"])
        if "check_e_r" in attrs:
            CHECKS[f"{c['method']} r={c['r']}"] = (float(attrs["check_e_r"]), bool(attrs["held"]))
    return [(*k, v) for k, v in out.items()]


def print_table(table: list[tuple]) -> None:
    trials = sorted({t for *_, v in table for t in v})
    print(f"{'controller':<11} {'candidate':<26} {'robot':<20} " + " ".join(f"{'t' + str(t):>6}" for t in trials)
          + f" {'mean':>6} {'worst':>6}")
    for ctrl, cand, robot, v in table:
        values = [v.get(t, np.nan) for t in trials]
        print(f"{ctrl:<11} {cand:<26} {robot:<20} " + " ".join(f"{e:6.3f}" for e in values)
              + f" {np.nanmean(values):6.3f} {np.nanmax(values):6.3f}")
    by_cand: dict[tuple, list] = {}
    for ctrl, cand, robot, v in table:
        by_cand.setdefault((ctrl, cand), []).extend(v.values())
    print("\nper controller and candidate, over every robot and reference:")
    for (ctrl, cand), values in by_cand.items():
        print(f"{ctrl:<11} {cand:<26} mean {np.nanmean(values):6.3f}  worst {np.nanmax(values):6.3f}  "
              f"({len(values)} runs)")
    if FITS:
        print("\ntraining e_y (closed loop, the estimate stage's default observer): "
              + ", ".join(f"{c} {e:.3f}" for c, e in FITS.items()))
    if CHECKS:
        print("check before deployment (e_r on the first training trial, nominal robot): "
              + ", ".join(f"{c} {e:.3f}{' (held at zero input)' if held else ''}" for c, (e, held) in CHECKS.items()))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--store", default="eelrom-store")
    ap.add_argument("--controllers", default="lopinf:18:40,17,36",
                    help="method:r:trials, several separated by ';'")
    ap.add_argument("--candidates", default=",".join(CANDIDATES))
    ap.add_argument("--report", action="store_true", help="instead: the complete runs of the robustness plan's "
                    "robustness experiment (the test references and robots, the defaults), as the tuning set's table")
    ap.add_argument("--workers", type=int, default=2)
    args = ap.parse_args()
    store = ArtifactStore(args.store)
    t0 = time.time()
    table = []
    with Executor("local" if args.workers > 1 else "sequential", workers=args.workers, quiet=True) as ex:
        if args.report:  # what `eelrom run robustness` has made so far
            plan = load_plan("robustness")
            table = rows(plan, store, "defaults", "robustness")
            planned = len(dict(stages.control_experiments(plan))["robustness"])
            done = sum(len(v) for *_, v in table)
            what = (f"report set: the robustness plan's feasible test references x configs/plants/robustness.yaml; "
                    f"{done} of its {planned} runs complete")
        else:
            for name in args.candidates.split(","):
                plan = tuning_plan(args.controllers, CANDIDATES[name])
                for stage in ("mesh", "simulate", "train", "control"):
                    stages.run_stage(stage, plan, store, ex, quiet=True)
                table += rows(plan, store, name)
            what = f"tuning set: feasible references of trials {TUNING_TRIALS} x configs/plants/tuning.yaml"
    print(what)
    print(f"{platform.processor() or platform.machine()}, {os.cpu_count()} cores; store {args.store}; "
          f"{time.time() - t0:.0f} s\n")
    print_table(table)


if __name__ == "__main__":
    main()
