"""What an artifact costs on object storage against a local directory, in the same run.

Two artifact shapes, each written, checked, opened and read back ``--repeat`` times through
``ArtifactStore`` on a local directory and on ``s3://`` (a moto S3 server on loopback, started
here; a real S3 endpoint adds its network latency to every request):

* a ROM: four small arrays (A, B, C, D of an r = 18 LOpInf ROM with 40 outputs and 6 inputs);
* a trial: the quick mesh's states (6,330 DOF x 1,001 samples, float64, 50 MB in chunks of 50
  samples) beside its inputs and outputs.

Printed per shape and store: ms per write (arrays, attributes, manifest, publication), per
``exists``, per ``open`` with its checksums verified (every object read once), per full read of
the arrays, and the ratios object store / local.

    python benchmarks/bench_store.py [--repeat 3] [--dof 6330] [--samples 1001]
"""

from __future__ import annotations

import argparse
import os
import platform
import socket
import subprocess
import sys
import tempfile
import time

import numpy as np

from eelrom.store import ArtifactRef, ArtifactStore


def moto_server() -> tuple[subprocess.Popen, str]:
    """A moto S3 server on a free loopback port, and its endpoint."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    proc = subprocess.Popen([sys.executable, "-m", "moto.server", "-H", "127.0.0.1", "-p", str(port)],
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    for _ in range(100):
        try:
            socket.create_connection(("127.0.0.1", port), timeout=0.2).close()
            break
        except OSError:
            time.sleep(0.1)
    return proc, f"http://127.0.0.1:{port}"


def shapes(dof: int, samples: int) -> dict[str, dict]:
    rng = np.random.default_rng(0)
    rom = {"A": (rng.standard_normal((18, 18)), ("state", "state_in"), None),
           "B": (rng.standard_normal((18, 6)), ("state", "input"), None),
           "C": (rng.standard_normal((40, 18)), ("output", "state"), None),
           "D": (np.zeros((40, 6)), ("output", "input"), None)}
    trial = {"states": (rng.standard_normal((dof, samples)), ("dof", "time"), (dof, 50)),
             "inputs": (rng.standard_normal((6, samples)), ("input", "time"), None),
             "outputs": (rng.standard_normal((40, samples)), ("output", "time"), None)}
    return {"ROM": rom, "trial": trial}


def timings(store: ArtifactStore, arrays: dict, repeat: int, tag: str) -> dict[str, float]:
    """ms per write, exists, verified open and full read, each the median over ``repeat`` artifacts."""
    out: dict[str, list] = {"write": [], "exists": [], "open": [], "read": []}
    for i in range(repeat):
        ref = ArtifactRef("bench", f"{tag}{i:02d}")
        t0 = time.perf_counter()
        with store.writer(ref, config={"i": i}) as w:
            for name, (data, dims, chunks) in arrays.items():
                w.write(name, data, dims, chunks)
        t1 = time.perf_counter()
        assert store.exists(ref)
        t2 = time.perf_counter()
        art = store.open(ref)  # the first open in this process: checksums too
        t3 = time.perf_counter()
        for name in arrays:
            art.load(name)
        t4 = time.perf_counter()
        for k, v in zip(out, (t1 - t0, t2 - t1, t3 - t2, t4 - t3)):
            out[k].append(1e3 * v)
    return {k: float(np.median(v)) for k, v in out.items()}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--dof", type=int, default=6330)
    ap.add_argument("--samples", type=int, default=1001)
    args = ap.parse_args()
    proc, endpoint = moto_server()
    os.environ.update({"AWS_ACCESS_KEY_ID": "bench", "AWS_SECRET_ACCESS_KEY": "bench",
                       "AWS_DEFAULT_REGION": "us-east-1", "FSSPEC_S3_ENDPOINT_URL": endpoint})
    print(f"machine: {platform.machine()}, {os.cpu_count()} cores, python {platform.python_version()}; "
          f"object store: moto S3 server on loopback")
    try:
        with tempfile.TemporaryDirectory() as tmp:
            stores = {"local": ArtifactStore(tmp), "s3": ArtifactStore("s3://eelrom-bench/store")}
            stores["s3"].create()
            for shape, arrays in shapes(args.dof, args.samples).items():
                mb = sum(a.nbytes for a, _, _ in arrays.values()) / 1e6
                res = {name: timings(st, arrays, args.repeat, shape) for name, st in stores.items()}
                print(f"\n{shape} ({mb:.2f} MB of arrays), ms per artifact, median of {args.repeat}:")
                print(f"  {'':6s} {'write':>9s} {'exists':>9s} {'open':>9s} {'read':>9s}")
                for name, r in res.items():
                    print(f"  {name:6s} " + " ".join(f"{r[k]:9.1f}" for k in ("write", "exists", "open", "read")))
                print(f"  {'ratio':6s} " + " ".join(f"{res['s3'][k] / max(res['local'][k], 1e-9):8.1f}x"
                                                     for k in ("write", "exists", "open", "read")))
    finally:
        proc.terminate()
        proc.wait(timeout=30)


if __name__ == "__main__":
    main()
