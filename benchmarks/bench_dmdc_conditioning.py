"""How much does a round-off-size change of the data move a DMDc ROM, as a function of q?

DMDc's A and B divide by the q kept singular values of Omega = [X; U]. This fits the
plan's DMDc ROM of one training trial on the trial's states, and on the states times
(1 + eps * noise), with the plan's own POD basis, and prints per q the ratio s_q / s_1
and the relative change of the first 300 Markov parameters C A^k B. It also refits the store's
ROM on the same data with one BLAS thread, as the pipeline's workers fit it, and with two
(a different summation order: round-off of another kind). The plan's stages
up to train are run into the store first where they are missing (the quick plan:
about 2 minutes).

    python benchmarks/bench_dmdc_conditioning.py [--plan quick] [--store eelrom-store]
        [--trial 40] [--r 2,18] [--eps 1e-12]

Described in docs/differences.md ("DMDc at the study's q is fitted to round-off").
"""

from __future__ import annotations

import argparse
import platform

import numpy as np
from threadpoolctl import threadpool_limits

from eelrom import stages
from eelrom.config import load_plan
from eelrom.parallel import Executor
from eelrom.rom import fit_dmdc
from eelrom.rom.basis import PODBasis
from eelrom.stages.train_estimate import load_rom
from eelrom.stages.mesh_simulate import centered_trial
from eelrom.store import ArtifactStore


def markov(rom, n: int = 300) -> np.ndarray:
    """(n, p, m) Markov parameters C A^k B, k = 0..n-1."""
    out, p = [], rom.B
    for _ in range(n):
        out.append(rom.C @ p)
        p = rom.A @ p
    return np.array(out)


def markov_change(new, old) -> str:
    """Relative change of the first 300 Markov parameters, or why it is not defined."""
    with np.errstate(over="ignore", invalid="ignore"):
        m1, m0 = markov(new), markov(old)
        change = np.linalg.norm(m1 - m0) / np.linalg.norm(m0)
    if not np.isfinite(change):
        rho = max(np.abs(np.linalg.eigvals(r.A)).max() for r in (new, old))
        return f"overflow (spectral radius {rho:.4g}: C A^k B leaves double range)"
    return f"{change:.1e}"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--plan", default="quick")
    ap.add_argument("--store", default="eelrom-store")
    ap.add_argument("--trial", type=int, default=40)
    ap.add_argument("--r", default="2,18")
    ap.add_argument("--eps", type=float, default=1e-12)
    args = ap.parse_args()
    plan, store = load_plan(args.plan, None), ArtifactStore(args.store)
    rs = [int(x) for x in args.r.split(",")]

    def dmdc_jobs():
        return [j for g in stages.stage_jobs(plan, "train").values() for j in g
                if j.config.get("method") == "dmdc" and j.config.get("trials") == [args.trial]
                and j.config.get("r") in rs]

    jobs = dmdc_jobs()
    if len(jobs) != len(rs):
        raise SystemExit(f"plan {plan.name!r} has no DMDc ROM on trial {args.trial} for each r in {rs}")
    if not all(store.exists(j.ref) for j in jobs):
        for stage in ("mesh", "simulate", "train"):
            stages.run_stage(stage, plan, store, Executor("sequential"), quiet=True)
    trial = centered_trial(store.open(jobs[0].upstream[f"trial{args.trial}"]))
    x, u, y = trial["states"], trial["inputs"], trial["outputs"]
    pod = store.open(jobs[0].upstream["pod"])
    basis = PODBasis(pod.load("vectors"), pod.load("values"))
    noisy = x * (1 + args.eps * np.random.default_rng(0).standard_normal(x.shape))
    print(f"plan {plan.name}, trial {args.trial} ({x.shape[0]} DOF), states times (1 + {args.eps:g} noise); "
          f"{platform.platform()}")
    for j in jobs:
        r, q_opt = j.config["r"], j.config["options"]["q"]
        stored = load_rom(store.open(j.ref))
        rank = stored.metadata["omega_rank"]
        with threadpool_limits(1):
            same = fit_dmdc([x], [u], [y], r=r, q=q_opt, dt=stored.dt, basis=basis)
        with threadpool_limits(2):
            two = fit_dmdc([x], [u], [y], r=r, q=q_opt, dt=stored.dt, basis=basis)
        print(f"r = {r}: the store's ROM keeps q = {stored.metadata['q']} of Omega's rank {rank}; refit on the same "
              f"data, one BLAS thread: Markov change {markov_change(same, stored)}; two threads: "
              f"{markov_change(two, stored)}")
        print("   q   s_q/s_1   Markov change")
        for q in sorted({rank, rank - 1, rank - 3, rank - 6, rank - 9, rank - 11}, reverse=True):
            if q < max(r, 1):
                continue
            clean = fit_dmdc([x], [u], [y], r=r, q=q, dt=stored.dt, basis=basis)
            pert = fit_dmdc([noisy], [u], [y], r=r, q=q, dt=stored.dt, basis=basis)
            s = clean.metadata["omega_singular_values"]
            print(f"  {q:3d}   {s[-1] / s[0]:.1e}   {markov_change(pert, clean)}")


if __name__ == "__main__":
    main()
