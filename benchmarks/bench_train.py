"""Training cost: eelrom's LOpInf and DMDc (r = 18) against an in-memory numpy SVD baseline, same run.

The cost of training depends on the data's size, not its physics, so trajectories
of the requested mesh size are synthesized (smooth low-rank motion, 30 modes of
sinusoids, plus small noise; n x 1001 per trial) and written once to a zarr store
on disk, as the simulate stage does. Each case runs in a fresh process so its peak
RSS is its own.

eelrom:   streamed POD (one trial in memory, merged basis of at most
          max(rank, per_trial_rank) columns), then LOpInf on r/2 = 9 vectors, or
          DMDc in the coordinates of a 1000-vector basis; trials are read from zarr
          one at a time, exactly as `eelrom train` does.
baseline: ``np.linalg.svd`` of the concatenated snapshot matrix held in memory (what
          LOpInf/DMDc implementations that hold all snapshots do first). Skipped when
          the snapshots alone would exceed ``--baseline-max-gib``.

    python benchmarks/bench_train.py --dof 35469 --trials 1,3,10,37
    python benchmarks/bench_train.py --dof 223638 --trials 3,10 --baseline-max-gib 6

docs/benchmarks.md describes it.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import resource
import shutil
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

K = 1001


def synth_trial(n: int, i: int, modes: int = 30):
    """(states (n, K), inputs (6, K), outputs (40, K)) of synthetic trial i."""
    shapes = np.random.default_rng(0).standard_normal((n, modes)) / np.sqrt(n)
    rng = np.random.default_rng(1000 + i)
    t = np.arange(K) * 0.01
    f = rng.uniform(0.1, 1.5, modes)
    amp = rng.uniform(0.1, 10.0, modes) / (1 + np.arange(modes))
    q = amp[:, None] * np.sin(2 * np.pi * f[:, None] * t + rng.uniform(0, 6.3, (modes, 1)))
    x = shapes @ q + 1e-6 * rng.standard_normal((n, K))
    w = np.sin(2 * np.pi * f[:3, None] * t)
    u = np.repeat(w, 2, axis=0) * np.tile([1, -1], 3)[:, None]
    return x, u, x[:40]


def write_store(root: Path, n: int, n_trials: int) -> None:
    """Synthetic trials 0..n_trials-1 as zarr arrays (float64, chunked by time like the trial store)."""
    import zarr

    root.mkdir(parents=True, exist_ok=True)
    for i in range(n_trials):
        path = root / f"trial{i}.zarr"
        if (path / "done").exists():
            continue
        shutil.rmtree(path, ignore_errors=True)
        x, u, y = synth_trial(n, i)
        g = zarr.open_group(str(path), mode="w")
        for name, a in (("states", x), ("inputs", u), ("outputs", y)):
            arr = g.create_array(name, shape=a.shape, dtype="f8", chunks=(a.shape[0], 128), compressors=None)
            arr[:] = a
        (path / "done").touch()


def case(kind: str, root: Path, n_trials: int) -> dict:
    import zarr

    from eelrom.rom import fit_dmdc, fit_lopinf
    from eelrom.rom.basis import pod_basis

    groups = [zarr.open_group(str(root / f"trial{i}.zarr"), mode="r") for i in range(n_trials)]
    states = [lambda g=g: g["states"][:] for g in groups]
    us, ys = [g["inputs"][:] for g in groups], [g["outputs"][:] for g in groups]
    t0 = time.perf_counter()
    if kind == "baseline":
        x = np.hstack([s() for s in states])
        t0 = time.perf_counter()
        np.linalg.svd(x, full_matrices=False)
    elif kind == "lopinf":
        basis = pod_basis(states, 9, per_trial_rank=200)
        fit_lopinf(states, us, ys, dt=0.01, r=18, basis=basis)
    else:
        basis = pod_basis(states, 1000, per_trial_rank=200)
        fit_dmdc(states, us, ys, r=18, basis=basis, dt=0.01)
    return {"seconds": time.perf_counter() - t0,
            "peak_gib": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2**20}


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--dof", type=int, default=35469)
    ap.add_argument("--trials", default="1,3,10")
    ap.add_argument("--data", default="/tmp/eelrom-bench-train", help="where the synthetic zarr trials go")
    ap.add_argument("--baseline-max-gib", type=float, default=1.0,
                    help="skip the baseline above this much snapshot data (its SVD is O(n K^2): 3 desktop trials "
                    "took 188 s, 10 did not finish in 28 min)")
    ap.add_argument("--keep", action="store_true", help="keep the synthetic store")
    ap.add_argument("--case", nargs=3, help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.case:
        print(json.dumps(case(args.case[0], Path(args.case[1]), int(args.case[2]))))
        return
    counts = [int(x) for x in args.trials.split(",")]
    root = Path(args.data) / f"n{args.dof}"
    t0 = time.perf_counter()
    write_store(root, args.dof, max(counts))
    data_gib = args.dof * K * 8 / 2**30
    print(f"machine: {platform.machine()}, {os.cpu_count()} cores, "
          f"{os.sysconf('SC_PAGE_SIZE') * os.sysconf('SC_PHYS_PAGES') / 2**30:.0f} GiB; n = {args.dof}, "
          f"K = {K} per trial ({data_gib:.2f} GiB of states each); store written in {time.perf_counter() - t0:.0f} s")
    for nt in counts:
        out = {}
        for kind in ("baseline", "lopinf", "dmdc"):
            if kind == "baseline" and nt * data_gib > args.baseline_max_gib:
                out[kind] = None
                continue
            r = subprocess.run([sys.executable, __file__, "--case", kind, str(root), str(nt)],
                               capture_output=True, text=True)
            out[kind] = json.loads(r.stdout) if r.returncode == 0 else {"seconds": float("nan"),
                                                                         "peak_gib": float("nan")}
        cells = [f"{k} " + (f"{v['seconds']:7.1f} s peak {v['peak_gib']:6.2f} GiB" if v else
                            f"skipped (needs > {nt * data_gib:.1f} GiB in memory)") for k, v in out.items()]
        print(f"{nt:3d} trials ({nt * data_gib:6.2f} GiB): " + " | ".join(cells), flush=True)
    if not args.keep:
        shutil.rmtree(root, ignore_errors=True)


if __name__ == "__main__":
    main()
