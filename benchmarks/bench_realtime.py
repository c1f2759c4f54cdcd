"""Real-time ROMPC in two processes: `eelrom serve` on one core, the FEM robot paced at dt on the other.

For each horizon T: the plan's control run (default: LOpInf r = 18 on the feasible reference
of the quick plan), run for --seconds of robot time at the plan's dt (100 Hz) in two ways:

in-process: the controller and the FEM plant in one loop (``Controller.step``, the
            control stage's loop), one thread;
two-process: ``eelrom serve --cpu 0`` and this process as the plant (``eelrom plant``'s loop,
            one thread, pinned to core 1), messages over loopback, ticks paced in real time.

Printed per T: the controller's step time (median, p99) as the server measured it, the round
trip the plant saw (median, p99), missed deadlines (a reply later than dt after the
measurement, or none), plant overruns (a cycle, FEM step included, that ended after the next
tick was due), the FEM step itself, and e_r of both loops side by side (equal to within the
solvers' tolerances when no deadline was missed). Last, the time one full garbage collection
of the plant process takes, which the loops avoid by freezing the collector's objects.

    python benchmarks/bench_realtime.py [--plan quick] [--store eelrom-store] [--seconds 10]
                                        [--horizons 499,50]

The store must hold the run's ROM and trials (`eelrom run quick --store S` makes them).
"""

from __future__ import annotations

import argparse
import gc
import os
import platform
import socket
import subprocess
import sys
import time

import numpy as np

ONE_THREAD = {"MKL_NUM_THREADS": "1", "OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1", "KMP_BLOCKTIME": "0"}


def free_endpoint() -> str:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return f"tcp://127.0.0.1:{s.getsockname()[1]}"


def in_process(store, job, steps: int) -> tuple[np.ndarray, np.ndarray]:
    """Outputs (p, steps + 1) as measured and inputs (m, steps) of the one-process loop."""
    from eelrom.stages import deployed_controller, measured_plant

    ctl = deployed_controller(store, job)
    plant, _ = measured_plant(store, job)
    y = np.empty((ctl.rom.p, steps + 1))
    u = np.empty((ctl.rom.m, steps))
    for k in range(steps):
        y[:, k] = plant.output()
        u[:, k] = ctl.step(y[:, k])
        plant.step(u[:, k])
    y[:, steps] = plant.output()
    return y, u


def two_process(args, plan_args: list[str], store, job, steps: int):
    """The paced plant in this process (core 1) against ``eelrom serve`` in a subprocess (core 0)."""
    from eelrom.remote.client import Client
    from eelrom.remote.plant import run_paced
    from eelrom.stages import measured_plant

    endpoint = free_endpoint()
    server = subprocess.Popen([sys.executable, "-m", "eelrom.cli", "serve", *plan_args, "--run", job.ref.key,
                               "--endpoint", endpoint, "--cpu", "0", "-q"], env={**os.environ, **ONE_THREAD})
    try:
        plant, dt = measured_plant(store, job)
        client = Client(endpoint, timeout=1.0)
        log = run_paced(plant, client, steps, dt, connect_seconds=120.0)
        client.close()
    finally:
        server.terminate()
        server.wait(30)
    return log


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--plan", default="quick")
    ap.add_argument("--store", default="eelrom-store")
    ap.add_argument("--method", default="lopinf")
    ap.add_argument("--r", type=int, default=18)
    ap.add_argument("--seconds", type=float, default=10.0)
    ap.add_argument("--horizons", default="499,50")
    args = ap.parse_args()
    if any(os.environ.get(k) != v for k, v in ONE_THREAD.items()):
        sys.exit(subprocess.call([sys.executable, *sys.argv], env={**os.environ, **ONE_THREAD}))
    from eelrom.config import load_plan
    from eelrom.control.metrics import tracking_error
    from eelrom.stages import select_control_run
    from eelrom.store import ArtifactStore

    os.sched_setaffinity(0, {1})
    store = ArtifactStore(args.store)
    print(f"machine: {platform.machine()}, {os.cpu_count()} cores, python {platform.python_version()}; "
          f"server on core 0, plant on core 1, one thread each")
    print(f"{'T':>4} | {'controller ms':>15} | {'round trip ms':>15} | {'missed':>6} | {'overruns':>8} | "
          f"{'FEM step ms':>11} | {'e_r in-process':>14} | {'e_r two-process':>15}")
    for horizon in (int(h) for h in args.horizons.split(",")):
        sets = [f"control.horizon={horizon}"]
        plan = load_plan(args.plan, sets)
        steps = int(round(args.seconds / plan.simulate.integrator.dt))
        sets.append(f"control.feasible_steps={steps}")
        plan = load_plan(args.plan, sets)
        job = select_control_run(plan, method=args.method, r=args.r)
        plan_args = [args.plan, *[a for s in sets for a in ("--set", s)], "--store", args.store]
        from eelrom.stages import deployed_controller

        reference = deployed_controller(store, job).reference
        y_ref, _ = in_process(store, job, steps)
        log = two_process(args, plan_args, store, job, steps)
        offset = store.open(job.upstream["dataset"]).load("neutral_output")[:, None]
        ref = reference[:, : steps + 1]
        e_in = tracking_error(ref, y_ref - offset)
        e_two = tracking_error(ref, log.outputs - offset)
        s = log.summary()
        print(f"{horizon:4d} | {s['controller_ms_median']:6.2f} / {s['controller_ms_p99']:6.2f} | "
              f"{s['round_trip_ms_median']:6.2f} / {s['round_trip_ms_p99']:6.2f} | {s['missed']:6d} | "
              f"{s['overruns']:8d} | {s['plant_step_ms_median']:11.2f} | {e_in:14.6f} | {e_two:15.6f}", flush=True)
    print(f"{steps} steps of {1e3 * plan.simulate.integrator.dt:g} ms each; controller and round trip: median / p99")
    gc.unfreeze()
    t0 = time.perf_counter()
    gc.collect()
    print(f"one full garbage collection of the plant process: {1e3 * (time.perf_counter() - t0):.1f} ms over "
          f"{len(gc.get_objects())} objects (eelrom serve and eelrom plant freeze them before their loops)")


if __name__ == "__main__":
    main()
