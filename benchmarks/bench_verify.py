"""What does artifact verification cost? Manifests written at completion, sizes and BLAKE3 checked on open.

Two parts, each timed against reading the same artifact's arrays (the work a stage does anyway):

The checksums are BLAKE3; SHA-256 over the same files is timed beside them as the baseline.

1. a desktop-sized trial artifact (44,436 DOF x 1001 samples of float64 states, chunked by 50
   time steps as the simulate stage writes them; the values are random, which zarr's compressor
   cannot shrink, so the files are as large as a real trial's or larger): the time to write the
   manifest, to check the sizes, to check the checksums, and to load every array;
2. every complete artifact of a store (default: the quick plan's ``eelrom-store``), the same but
   the manifest write (the store is only read).

    python benchmarks/bench_verify.py [--store eelrom-store] [--dof 44436] [--samples 1001]
"""

from __future__ import annotations

import argparse
import os
import platform
import tempfile
import time
from pathlib import Path

import numpy as np

from eelrom.store import ArtifactRef, ArtifactStore, file_digest, manifest_problems, write_manifest


def timed(fn) -> float:
    t0 = time.perf_counter()
    fn()
    return time.perf_counter() - t0


def size_of(path: Path) -> int:
    return sum(p.stat().st_size for p in path.rglob("*") if p.is_file())


def load_all(store: ArtifactStore, ref: ArtifactRef) -> None:
    art = store.open(ref, verify=False)
    for name in art.group.array_keys():
        art.load(name)


def digest_files(path: Path, algorithm: str) -> None:
    """Checksums of every file below ``path``: BLAKE3 (eelrom's manifests) or SHA-256 (git-annex's
    default key, the baseline)."""
    for p in path.rglob("*"):
        if p.is_file():
            file_digest(p, algorithm)


def row(label: str, store: ArtifactStore, refs: list[ArtifactRef], write: bool) -> None:
    paths = [store.path(r) for r in refs]
    nbytes = sum(size_of(p) for p in paths)
    t_manifest = timed(lambda: [write_manifest(p) for p in paths]) if write else float("nan")
    t_sizes = timed(lambda: [manifest_problems(p, checksums=False) for p in paths])
    t_sums = timed(lambda: [digest_files(p, "blake3") for p in paths])
    t_sha = timed(lambda: [digest_files(p, "sha256") for p in paths])
    t_load = timed(lambda: [load_all(store, r) for r in refs])
    print(f"{label:34s} {len(refs):5d} {nbytes / 2**20:9.1f} | {t_manifest:8.3f} {t_sizes:7.4f} {t_sums:8.3f} "
          f"{t_sha:8.3f} | {t_load:7.3f} | {t_sums / t_load:6.2f} {t_sizes / t_load:8.4f}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--store", default="eelrom-store")
    ap.add_argument("--dof", type=int, default=44436)
    ap.add_argument("--samples", type=int, default=1001)
    args = ap.parse_args()
    print(f"{os.cpu_count()} cores, {platform.processor() or platform.machine()}")
    print(f"{'artifacts':34s} {'count':>5s} {'MiB':>9s} | {'manifest':>8s} {'sizes':>7s} {'blake3':>8s} "
          f"{'sha256':>8s} | {'load':>7s} | {'b3/load':>6s} {'size/load':>8s}   (seconds; sha256: the baseline)")
    with tempfile.TemporaryDirectory() as tmp:
        store = ArtifactStore(tmp)
        ref = ArtifactRef("simulate", "desktop-sized")
        rng = np.random.default_rng(0)
        with store.writer(ref, config={}) as w:
            states = w.create("states", (args.dof, args.samples), np.float64, ("dof", "time"), chunks=(args.dof, 50))
            for start in range(0, args.samples, 50):
                stop = min(start + 50, args.samples)
                states[:, start:stop] = rng.standard_normal((args.dof, stop - start))
            w.write("outputs", rng.standard_normal((40, args.samples)), ("output", "time"))
            w.write("inputs", rng.standard_normal((6, args.samples)), ("input", "time"))
        row(f"desktop-sized trial ({args.dof} DOF)", store, [ref], write=True)
    if Path(args.store).is_dir():
        store = ArtifactStore(args.store)
        refs = store.complete_refs()
        if refs:
            row(f"store {args.store}", store, refs, write=False)
    else:
        print(f"(no store at {args.store}: `eelrom run` makes the quick plan's)")


if __name__ == "__main__":
    main()
