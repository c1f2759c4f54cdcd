"""Which Markov estimate does ERA's ``markov='auto'`` take, and how well does each predict held-out trials?

For every ERA ROM of the plan's training sweep, fits the direct (``Y U^+``, one trial) and the OKID
estimate, and prints per ROM: each realization's spectral radius, its training output error, its
open-loop e_y on the plan's other trials (mean), the choice of the stability-only rule (direct
unless its realization's spectral radius exceeds the limit) and the choice of the evidence rule
that ``fit_era`` uses by default (the smaller training error among stable realizations). The
plan's trials are simulated into the store first where they are missing.

    python benchmarks/bench_era_markov.py [--plan quick] [--store eelrom-store]
"""

from __future__ import annotations

import argparse
import platform

import numpy as np

from eelrom import stages
from eelrom.config import load_plan
from eelrom.parallel import Executor
from eelrom.rom import fit_era
from eelrom.rom.era import STABLE_RADIUS
from eelrom.stages.mesh_simulate import centered_trial
from eelrom.store import ArtifactStore


def relative_error(y: np.ndarray, y_hat: np.ndarray) -> float:
    return float(np.linalg.norm(y - y_hat) / np.linalg.norm(y))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--plan", default="quick")
    ap.add_argument("--store", default="eelrom-store")
    args = ap.parse_args()
    plan, store = load_plan(args.plan, None), ArtifactStore(args.store)
    with Executor("sequential", quiet=True) as ex:
        stages.run_stage("simulate", plan, store, ex, force=False, quiet=True)
    trials = {t: centered_trial(store.open(stages.trial_job(plan, t).ref), states=False)
              for t in plan.simulate.trial_numbers}
    dt = plan.simulate.integrator.dt
    roms = [j for j in stages.train_jobs(plan)[1] if j.config["method"] == "era"]
    print(f"plan {plan.name}, {len(trials)} trials of {plan.simulate.steps} steps; "
          f"{platform.processor() or platform.machine()}; radius limit {STABLE_RADIUS}")
    print(f"{'trials':>12s} {'r':>3s} | {'direct: radius  train  held-out':>31s} | "
          f"{'okid: radius  train  held-out':>29s} | stability rule | evidence rule")
    for job in roms:
        tr, r, opts = job.config["trials"], job.config["r"], job.config["options"]
        us, ys = [trials[t]["inputs"] for t in tr], [trials[t]["outputs"] for t in tr]
        tests = [t for t in trials if t not in tr]
        cells, stats = [], {}
        for mk in ("direct", "okid"):
            if mk == "direct" and len(tr) > 1:
                cells.append(f"{'-':>31s}")
                continue
            rom = fit_era(us, ys, r=r, dt=dt, hankel_size=opts["hankel_size"], order=opts["order"], markov=mk,
                          ridge=opts["ridge"])
            radius = float(np.abs(np.linalg.eigvals(rom.A)).max())
            train = float(np.sqrt(sum(np.linalg.norm(y - rom.simulate(u)) ** 2 for u, y in zip(us, ys))
                                  / sum(np.linalg.norm(y) ** 2 for y in ys)))
            held = float(np.mean([relative_error(trials[t]["outputs"], rom.simulate(trials[t]["inputs"]))
                                  for t in tests])) if tests else float("nan")
            stats[mk] = (radius, train, held)
            cells.append(f"{radius:13.4f} {train:6.3g} {held:9.3g}")
        old = "direct" if "direct" in stats and stats["direct"][0] <= STABLE_RADIUS else "okid"
        new = fit_era(us, ys, r=r, dt=dt, hankel_size=opts["hankel_size"], order=opts["order"],
                      ridge=opts["ridge"]).metadata["markov"]
        print(f"{str(tr):>12s} {r:3d} | {cells[0]} | {cells[1]:>29s} | {old:>6s} e_y {stats[old][2]:.3f} | "
              f"{new:>6s} e_y {stats[new][2]:.3f}")


if __name__ == "__main__":
    main()
