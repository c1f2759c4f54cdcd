"""Scaling on a Dask scheduler: one CPU-bound slice of a plan on 1 and on 2 single-thread workers.

The slice is ``--runs`` control runs of the plan (by default 6 feasible-reference runs and one
bio run, of LOpInf r = 18: the bio run has twice the steps and comes last in the plan's order,
so that 2 workers in plan order end with it alone, 5 short runs' time, where longest first
balances them at 4).
Each configuration starts a ``dask scheduler`` and ``dask worker`` processes (one thread each,
one BLAS thread; each has imported eelrom's stages before the clock starts, as a worker that has
run earlier stages has) on loopback and runs the slice into a fresh store that holds, as links into
``--store``, the slice's upstream artifacts and every other complete control run (the history the
cost model reads). Printed: the makespan with 1 worker, with 2 workers in the plan's order and
longest first (``execution.order: cost``), each the mean of ``--rounds`` runs taken in turn
(the machine's speed drifts between minutes), the efficiency T1 / (2 T2) and the ratio of the
two orders.

    python benchmarks/bench_scaling.py [--plan paper-quick] [--store eelrom-store] [--runs 7]

The store must hold the plan's ROMs and trials (``eelrom run paper-quick`` makes them).
"""

from __future__ import annotations

import argparse
import os
import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from eelrom import stages
from eelrom.config import load_plan
from eelrom.parallel import WORKER_ENVIRON, Executor
from eelrom.stages.execute import run_jobs
from eelrom.store import ArtifactStore


def slice_of(plan, store: ArtifactStore, runs: int, method: str) -> list:
    """``runs`` - 1 feasible runs and one bio run of ``method`` whose upstream artifacts are complete,
    in plan order (the bio run last)."""
    ready = [j for j in stages.control_jobs(plan)[2] if j.config["controller"]["method"] == method
             and all(store.exists(r) for r in j.upstream.values() if r.stage != "control")]
    feasible = [j for j in ready if j.config["reference"]["kind"] == "feasible"][:runs - 1]
    bio = [j for j in ready if j.config["reference"]["kind"] == "bio"][:1]
    if len(feasible) < runs - 1 or not bio:
        raise SystemExit(f"the store holds the upstream artifacts of {len(feasible)} feasible and {len(bio)} bio "
                         f"{method} runs of plan '{plan.name}'; run `eelrom run {plan.name}` first")
    return feasible + bio


def linked_store(source: ArtifactStore, jobs: list, root: Path) -> ArtifactStore:
    """A store at ``root`` whose artifacts are links to ``source``'s: the jobs' upstream artifacts and every
    complete control run but the jobs'."""
    skip = {j.ref.key for j in jobs}
    refs = {r for j in jobs for r in j.upstream.values()}
    refs |= {r for r in source.complete_refs() if r.stage == "control" and r.key not in skip}
    for r in refs:
        (root / r.stage).mkdir(parents=True, exist_ok=True)
        (root / r.stage / r.key).symlink_to(source.path(r))
    return ArtifactStore(root)


def cluster(workers: int, work: Path):
    """A ``dask scheduler`` and ``workers`` single-thread ``dask worker`` processes on loopback."""
    env = {**os.environ, **{k: str(v) for k, v in WORKER_ENVIRON.items()}}
    bindir = Path(sys.executable).parent
    sched_file = work / f"scheduler-{workers}.json"
    procs = [subprocess.Popen([str(bindir / "dask"), "scheduler", "--host", "127.0.0.1", "--port", "0",
                               "--dashboard-address", ":0", "--scheduler-file", str(sched_file)],
                              env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)]
    for _ in range(200):
        if sched_file.exists():
            break
        time.sleep(0.1)
    procs += [subprocess.Popen([str(bindir / "dask"), "worker", "--scheduler-file", str(sched_file), "--nthreads", "1",
                                "--nworkers", "1", "--no-nanny", "--host", "127.0.0.1"],
                               env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL) for _ in range(workers)]
    import json

    from distributed import Client

    address = json.loads(sched_file.read_text())["address"]
    with Client(address) as client:
        client.wait_for_workers(workers, timeout=60)
        client.run(_warm)
    return address, procs


def _warm() -> None:
    """Import what a control run uses (a worker that ran earlier stages has)."""
    import eelrom.control.mpc  # noqa: F401
    import eelrom.fem.simulator  # noqa: F401
    import eelrom.stages.execute  # noqa: F401


def makespan(source: ArtifactStore, jobs: list, workers: int, order: str, work: Path) -> float:
    """Seconds to run ``jobs`` on a fresh linked store with ``workers`` workers in ``order``."""
    root = Path(tempfile.mkdtemp(dir=work))
    store = linked_store(source, jobs, root)
    address, procs = cluster(workers, work)
    try:
        with Executor("distributed", scheduler=address, quiet=True) as ex:
            t0 = time.perf_counter()
            summary = run_jobs(store, jobs, ex, False, "control runs", True, order)
            seconds = time.perf_counter() - t0
        assert len(summary.computed) == len(jobs), summary
    finally:
        for p in procs[::-1]:
            p.terminate()
        for p in procs:
            try:
                p.wait(timeout=10)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()
    return seconds


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--plan", default="paper-quick")
    ap.add_argument("--store", default="eelrom-store")
    ap.add_argument("--runs", type=int, default=7)
    ap.add_argument("--method", default="lopinf")
    ap.add_argument("--rounds", type=int, default=2, help="runs of each configuration, taken in turn")
    args = ap.parse_args()
    plan, source = load_plan(args.plan), ArtifactStore(args.store)
    jobs = slice_of(plan, source, args.runs, args.method)
    print(f"machine: {platform.machine()}, {os.cpu_count()} cores, python {platform.python_version()}")
    print(f"slice: {len(jobs)} {args.method} control runs of plan '{plan.name}' "
          f"({', '.join(str(j.config['mpc']['steps']) for j in jobs)} steps, in plan order)")
    with tempfile.TemporaryDirectory() as tmp:
        work = Path(tmp)
        configs = {"1 worker": (1, "plan"), "2 workers, plan order": (2, "plan"), "2 workers, longest first": (2, "cost")}
        runs: dict[str, list[float]] = {name: [] for name in configs}
        for _ in range(args.rounds):  # alternating, so that a slow spell of the machine hits each alike
            for name, (workers, order) in configs.items():
                runs[name].append(makespan(source, jobs, workers, order, work))
                print(f"  {name}: {runs[name][-1]:.1f} s", flush=True)
        t1 = float(np.mean(runs["1 worker"]))
        for name, times in runs.items():
            t = float(np.mean(times))
            eff = "" if name == "1 worker" else f", efficiency {t1 / (2 * t):.2f}"
            print(f"{name + ':':26s} makespan {t:6.1f} s (mean of {', '.join(f'{x:.1f}' for x in times)}){eff}")
        ratio = np.mean(runs["2 workers, plan order"]) / np.mean(runs["2 workers, longest first"])
        print(f"longest first: {ratio:.2f}x the plan order's speed")

if __name__ == "__main__":
    main()
