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
STUDY = ["control.observer=luenberger", "control.weights=study", "control.disturbance_gain=0.0",
         "control.disturbance_model=constant", "control.max_spectral_radius=null", "control.back_off=false"]
CANDIDATES = {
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
}


def tuning_plan(controllers: str, candidate: list[str]):
    """The quick plan on the tuning set with one candidate's settings."""
    specs = ", ".join(f"{{method: {m}, r: {r}, trials: [{t}]}}" for m, r, t in
                      (c.split(":") for c in controllers.split(";")))
    return load_plan(None, [f"simulate.run_trials=[40,17,36,{','.join(map(str, TUNING_TRIALS))}]",
                            f"control.feasible_trials={TUNING_TRIALS}", "control.plants=tuning",
                            f"control.controllers=[{specs}]", *candidate])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--store", default="eelrom-store")
    ap.add_argument("--controllers", default="lopinf:18:40,17,36",
                    help="method:r:trials, several separated by ';'")
    ap.add_argument("--candidates", default=",".join(CANDIDATES))
    ap.add_argument("--workers", type=int, default=2)
    args = ap.parse_args()
    store = ArtifactStore(args.store)
    t0 = time.time()
    table = {}
    with Executor("local" if args.workers > 1 else "sequential", workers=args.workers, quiet=True) as ex:
        for name in args.candidates.split(","):
            plan = tuning_plan(args.controllers, CANDIDATES[name])
            for stage in ("mesh", "simulate", "train", "control"):
                stages.run_stage(stage, plan, store, ex, quiet=True)
            for job in stages.stage_jobs(plan, "control")["control"]:
                c = job.config["controller"]
                art = store.open(job.ref)
                table.setdefault((f"{c['method']} r={c['r']}", name), {})[
                    (job.config["reference"]["trial"], job.config.get("plant", {}).get("name", "nominal"))] = \
                    float(art.attrs["e_r"])
    plants = sorted({p for v in table.values() for _, p in v}, key=lambda p: (p != "nominal", p))
    print(f"tuning set: feasible references of trials {TUNING_TRIALS} x robots {', '.join(plants)}")
    print(f"{platform.processor() or platform.machine()}, {os.cpu_count()} cores; store {args.store}; "
          f"{time.time() - t0:.0f} s\n")
    head = f"{'controller':<12} {'candidate':<26} " + " ".join(f"{p[:12]:>12}" for p in plants)
    print(head + f" {'mean':>7} {'worst':>7}")
    for (ctrl, name), v in table.items():
        per_plant = [np.mean([e for (t, p), e in v.items() if p == plant]) for plant in plants]
        values = list(v.values())
        print(f"{ctrl:<12} {name:<26} " + " ".join(f"{e:12.3f}" for e in per_plant)
              + f" {np.mean(values):7.3f} {np.max(values):7.3f}")


if __name__ == "__main__":
    main()
