"""Training cost: eelrom's LOpInf and DMDc (r = 18) against an in-memory numpy SVD baseline, same run.

The cost of training depends on the data's size, not its physics, so trajectories
of the requested mesh size are synthesized: smooth low-rank motion (30 modes,
sinusoids) plus small noise, n x 1001 per trial. Each case runs in a fresh
process so its peak RSS is its own.

eelrom:   POD one trial at a time (Gram matrices) + LOpInf; DMDc from Gram matrices.
baseline: ``np.linalg.svd`` of the concatenated snapshot matrix (what LOpInf/DMDc
          implementations that hold all snapshots do first).

    python benchmarks/bench_train.py --dof 35469 --trials 1,3,10

Measured (2 cores, desktop size n = 35,469): 1 trial: baseline SVD 13.4 s / 1.16 GiB,
LOpInf 2.65 s / 0.60 GiB, DMDc 1.70 s / 0.98 GiB; 3 trials: baseline 79.1 s / 3.63 GiB,
LOpInf 3.35 s / 1.13 GiB, DMDc 22.1 s / 3.13 GiB; 10 trials did not finish within the
15-minute budget of that run. Peak RSS includes the synthesized trials held in memory.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import resource
import subprocess
import sys
import time

import numpy as np


def synth_trials(n: int, n_trials: int, k: int = 1001, modes: int = 30, seed: int = 0):
    """Yield (states (n, k), inputs (6, k), outputs (40, k)) one trial at a time."""
    rng = np.random.default_rng(seed)
    shapes = rng.standard_normal((n, modes)) / np.sqrt(n)
    t = np.arange(k) * 0.01
    for i in range(n_trials):
        f = rng.uniform(0.1, 1.5, modes)
        amp = rng.uniform(0.1, 10.0, modes) / (1 + np.arange(modes))
        q = amp[:, None] * np.sin(2 * np.pi * f[:, None] * t + rng.uniform(0, 6.3, (modes, 1)))
        x = shapes @ q + 1e-6 * rng.standard_normal((n, k))
        w = np.sin(2 * np.pi * f[:3, None] * t)
        u = np.repeat(w, 2, axis=0) * np.tile([1, -1], 3)[:, None]
        yield x, u, x[:40]


def case(kind: str, n: int, n_trials: int) -> dict:
    from eelrom.rom import fit_dmdc, fit_lopinf
    from eelrom.rom.basis import pod_basis

    t0 = time.perf_counter()
    if kind == "baseline":
        x = np.hstack([x for x, _, _ in synth_trials(n, n_trials)])
        t0 = time.perf_counter()
        np.linalg.svd(x, full_matrices=False)
    elif kind == "lopinf":
        data = list(synth_trials(n, n_trials))
        t0 = time.perf_counter()
        basis = pod_basis([d[0] for d in data], 9, per_trial_rank=100)
        fit_lopinf([d[0] for d in data], [d[1] for d in data], [d[2] for d in data], dt=0.01, r=18, basis=basis)
    else:
        data = list(synth_trials(n, n_trials))
        t0 = time.perf_counter()
        fit_dmdc([d[0] for d in data], [d[1] for d in data], [d[2] for d in data], r=18)
    return {"seconds": time.perf_counter() - t0,
            "peak_gib": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2**20}


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--dof", type=int, default=35469)
    ap.add_argument("--trials", default="1,3,10")
    ap.add_argument("--case", nargs=3, help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.case:
        print(json.dumps(case(args.case[0], int(args.case[1]), int(args.case[2]))))
        return
    print(f"machine: {platform.node()} {platform.machine()}, {os.cpu_count()} cores; n = {args.dof}, K = 1001 per trial")
    data_gib = args.dof * 1001 * 8 / 2**30
    for nt in (int(x) for x in args.trials.split(",")):
        out = {}
        for kind in ("baseline", "lopinf", "dmdc"):
            r = subprocess.run([sys.executable, __file__, "--case", kind, str(args.dof), str(nt)],
                               capture_output=True, text=True)
            out[kind] = json.loads(r.stdout) if r.returncode == 0 else {"seconds": float("nan"), "peak_gib": float("nan")}
        print(f"{nt:3d} trials ({nt * data_gib:6.2f} GiB of states): "
              + " | ".join(f"{k} {v['seconds']:7.2f} s peak {v['peak_gib']:6.2f} GiB" for k, v in out.items()),
              flush=True)


if __name__ == "__main__":
    main()
