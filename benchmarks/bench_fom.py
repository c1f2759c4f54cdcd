"""Full-order model step time: eelrom's simulator against a plain baseline, in the same run.

eelrom:   compiled element loop + CG preconditioned by a reused sparse factorization,
          rotated to the current nodal frames and refactored once a solve costs more CG
          iterations than the average since the last factorization; timed with each
          factorization backend (MKL PARDISO where pypardiso is installed, with a double
          and a single precision factor, and SciPy's SuperLU); the speed-up is that of
          the default configuration.
baseline: the numpy reference assembly of the same tangent and scipy's `spsolve`
          (SuperLU, default ordering) every step.

Both integrate trial 40's inputs (all segments, 1.5 Hz, A_H = --a-high kPa, about
the calibrated 15-degree value) from rest with the same backward Euler step, so
their states agree to the solver tolerance (printed). Times are means over the
steps (refactorizations included), i.e. what a trial costs per step.

    python benchmarks/bench_fom.py                 # tiny, quick, desktop
    python benchmarks/bench_fom.py --paper         # also one step at paper scale (slow)
    python benchmarks/bench_fom.py --mesh-store S  # keep the meshes in an eelrom store S (desktop: 3 min)
    python benchmarks/bench_fom.py --against REV   # also the working copy against git revision REV, in child processes
    python benchmarks/bench_fom.py --shared        # also the quick step beside a process that holds one core

``--shared`` times the default step on the quick mesh alone with PARDISO on every core, then
beside a busy process, with PARDISO on every core and with the threads eelrom chooses from
the cores free (``eelrom.fem.linear_solve.step_mkl_threads``).
"""

from __future__ import annotations

import argparse
import os
import platform
import resource
import time
from dataclasses import replace

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from eelrom.config import MeshConfig, load_yaml, package_data_dir
from eelrom.fem.model import reference_force
from eelrom.mesh.geometry import build_mesh
from eelrom.fem.linear_solve import OPENMP_SET, pardiso_available, resolve_factorization
from eelrom.fem.params import Dataset, Integrator, Material
from eelrom.fem.trials import build_simulator, trial_inputs

#: A_H (kPa) of the paper-scale step: the quick mesh's 80 kPa inverts an element of the paper
#: mesh's finer chamber walls at step 9; 57.39 kPa is near the desktop mesh's calibrated A_H
PAPER_A_HIGH = 57.39


def preset(name: str) -> MeshConfig:
    return MeshConfig.model_validate(load_yaml(package_data_dir("configs") / "mesh" / f"{name}.yaml"))


def baseline_step(sim, u):
    """One backward Euler step: numpy assembly, spsolve from scratch."""
    c, m, s = sim.integrator, sim.model, sim.state
    h, a, b = c.dt, c.rayleigh_mass, c.rayleigh_stiffness
    f_int, k = reference_force(m, s.x)
    f = (f_int + sim.external_force(s.x, u))[m.free]
    lhs = (k * (h * b + h * h) + sp.diags((1 + h * a) * sim.mass_free)).tocsc()
    v = s.v.copy()
    v[m.free] = spla.spsolve(lhs, sim.mass_free * s.v[m.free] + h * f)
    s.x = s.x + h * v
    s.v = v


def time_steps(step, n):
    times = []
    for k in range(n):
        t0 = time.perf_counter()
        step(k)
        times.append(time.perf_counter() - t0)
    return np.array(times)


def load_or_build(name: str, mesh_store: str | None):
    """Mesh a preset (and keep it in ``mesh_store`` when given); returns (mesh, seconds to mesh)."""
    t0 = time.perf_counter()
    cfg = preset(name)
    if mesh_store is None:
        return build_mesh(cfg.geometry.params(), cfg.params()), time.perf_counter() - t0
    from eelrom.stages import load_mesh, write_mesh
    from eelrom.stages.jobs import _job
    from eelrom.store import ArtifactStore

    store, job = ArtifactStore(mesh_store), _job("mesh", cfg.model_dump(mode="json"), {}, "eelrom mesh")
    if not store.exists(job.ref):
        mesh = build_mesh(cfg.geometry.params(), cfg.params())
        with store.writer(job.ref, config=job.config, upstream={}) as w:
            write_mesh(w, mesh)
    return load_mesh(store.open(job.ref)), time.perf_counter() - t0


REVISION_STEPS = """
import json, sys, time
sys.path.insert(0, sys.argv[1] + "/benchmarks")
import eelrom
assert eelrom.__file__.startswith(sys.argv[1]), eelrom.__file__
from bench_fom import load_or_build
from eelrom.fem.params import Dataset, Integrator
from eelrom.fem.trials import build_simulator, trial_inputs
name, mesh_store, steps, a_high = sys.argv[2], sys.argv[3] or None, int(sys.argv[4]), float(sys.argv[5])
mesh, _ = load_or_build(name, mesh_store)
integ = Integrator()
u = trial_inputs(40, a_high, Dataset(), steps + 1, integ.dt)
sim = build_simulator(mesh, integrator=integ)
sim.step(u[:, 0])
t0 = time.perf_counter()
for k in range(steps):
    sim.step(u[:, k + 1])
st = sim.solver.stats
print(json.dumps({"ms": 1e3 * (time.perf_counter() - t0) / steps, "factorizations": st.factorizations,
                  "cg_per_step": st.cg_iterations / st.solves}))
"""


def time_revision(rev: str | None, name: str, steps: int, a_high: float, mesh_store: str | None) -> dict:
    """The default step of eelrom at git revision ``rev`` (None: the working copy as it is) on the same mesh
    and inputs (the first step untimed, as :func:`bench_mesh`), in a child process (:func:`run_in_tree`).
    Returns ms per step, factorizations, CG per step."""
    return run_in_tree(rev, REVISION_STEPS, [name, mesh_store or "", str(steps), str(a_high)])


def run_in_tree(rev: str | None, script: str, args: list[str]) -> dict:
    """Run ``script`` (Python source; ``sys.argv[1]`` is the tree, then ``args``) with eelrom at git
    revision ``rev`` (None: the working copy as it is) in a child process that inherits this one's thread
    settings (less the OpenMP ones the working copy's eelrom set, :data:`~eelrom.fem.linear_solve.OPENMP_SET`,
    so that a revision gets its own); a revision runs from a temporary worktree, its working
    directory, so that it imports that tree's eelrom. Returns the JSON object the script prints last."""
    import json
    import subprocess
    import sys
    import tempfile

    repo = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    environ = {k: v for k, v in os.environ.items() if k not in OPENMP_SET}

    def run(tree):
        out = subprocess.run([sys.executable, "-c", script, tree, *args], check=True, capture_output=True, text=True,
                             cwd=tree, env={**environ, "PYTHONPATH": tree})
        return json.loads(out.stdout.strip().splitlines()[-1])

    if rev is None:
        return run(repo)
    with tempfile.TemporaryDirectory() as tmp:
        tree = os.path.join(tmp, "tree")
        subprocess.run(["git", "-C", repo, "worktree", "add", "--detach", tree, rev], check=True, capture_output=True)
        try:
            return run(tree)
        finally:
            subprocess.run(["git", "-C", repo, "worktree", "remove", "--force", tree], capture_output=True)


def against(rev: str, name: str, steps: int, a_high: float, mesh_store: str | None, rounds: int = 2) -> str:
    """This tree against revision ``rev``, each timed in its own child process, alternating for
    ``rounds`` rounds (a child and this process differ by more than the changes measured, and the
    machine drifts between runs); a line with every run and the ratio of the means."""
    runs = {"now": [], rev: []}
    for _ in range(rounds):
        for label in runs:
            runs[label].append(time_revision(None if label == "now" else rev, name, steps, a_high, mesh_store))
    now, old = (np.mean([r["ms"] for r in runs[k]]) for k in ("now", rev))
    detail = "; ".join(f"{k}: " + ", ".join(f"{r['ms']:.1f}" for r in v) + f" ms ({v[0]['factorizations']} "
                       f"factorizations, CG {v[0]['cg_per_step']:.1f}/step)" for k, v in runs.items())
    return f"each in a child process, alternating: {detail} -> the working copy {old / now:.2f}x the speed of {rev}"


def shared(name: str, steps: int, a_high: float, mesh_store: str | None) -> str:
    """The default step alone on every core, then beside a process spinning on one core with PARDISO
    on every core and on the threads chosen from the free cores; one line."""
    import subprocess
    import sys

    mesh, _ = load_or_build(name, mesh_store)
    integ = Integrator()
    u = trial_inputs(40, a_high, Dataset(), steps + 1, integ.dt)
    cores = os.cpu_count() or 1

    def ms_per_step(threads):
        sim = build_simulator(mesh, integrator=integ)
        chosen = sim.mkl_threads
        if threads is not None:
            sim.mkl_threads = threads
        sim.step(u[:, 0])
        return 1e3 * time_steps(lambda k: sim.step(u[:, k + 1]), steps).mean(), chosen

    alone, _ = ms_per_step(cores)
    spin = subprocess.Popen([sys.executable, "-c", "while True: pass"])
    try:
        time.sleep(1.0)
        every, _ = ms_per_step(cores)
        free, chosen = ms_per_step(None)
    finally:
        spin.kill()
    return (f"{name}, {steps} steps: alone, PARDISO on {cores} threads {alone:.1f} ms/step; beside a process holding "
            f"one core: {cores} threads {every:.1f} ms/step ({every / alone:.1f}x alone), threads from the free "
            f"cores ({chosen}) {free:.1f} ms/step ({free / alone:.1f}x alone, {every / free:.2f}x the speed of "
            f"{cores} threads)")


def element_pass(sim, repeats: int = 10) -> dict:
    """The element pass at the simulator's state: best of ``repeats`` (ms) of the compiled pass with
    the default projected tangent on one thread and on the step's threads (``sim.pass_threads``),
    with the plain corotational one, forces alone, and numpy's batched reference
    (:func:`eelrom.fem.model.reference_force`, which the baseline step runs)."""
    m, x = sim.model, sim.state.x

    def best(fn, n):
        fn()
        return 1e3 * min(time_steps(lambda _: fn(), n))

    out = {"projected": best(lambda: m.force_and_tangent(x), repeats), "threads": sim.pass_threads,
           "projected_threads": best(lambda: m.force_and_tangent(x, threads=sim.pass_threads), repeats),
           "forces": best(lambda: m.force_and_tangent(x, want_matrix=False), repeats),
           "numpy": best(lambda: reference_force(m, x), 2)}
    kind, m.tangent_kind = m.tangent_kind, "corotational"
    try:
        out["corotational"] = best(lambda: m.force_and_tangent(x), repeats)
    finally:
        m.tangent_kind = kind
    return out


def bench_mesh(name: str, n_eelrom: int, n_base: int, a_high: float, mesh_store: str | None) -> dict:
    mesh, t_mesh = load_or_build(name, mesh_store)
    integ = Integrator()
    u = trial_inputs(40, a_high, Dataset(), max(n_eelrom, n_base) + 1, integ.dt)
    runs = {}
    backends = {"superlu": ("superlu", "double")}
    if pardiso_available():
        backends = {"pardiso": ("pardiso", "double"), "pardiso-f32": ("pardiso", "single"), **backends}
    for label, (factorization, precision) in backends.items():
        sim = build_simulator(mesh, Material(), replace(integ, factorization=factorization, factor_precision=precision))
        sim.step(u[:, 0])  # compile the kernels, first factorization
        ts = time_steps(lambda k: sim.step(u[:, k + 1]), n_eelrom)
        runs[label] = (sim, ts)
    # CG's start: the default Galerkin guess over 12 recent velocities against 2 (which contains
    # linear extrapolation), same backend as the default
    short = build_simulator(mesh, Material(), replace(integ, guess_history=2))
    short.step(u[:, 0])
    t_short = time_steps(lambda k: short.step(u[:, k + 1]), n_eelrom)
    chosen = resolve_factorization(integ.factorization)
    if chosen == "pardiso" and integ.factor_precision == "single":
        chosen = "pardiso-f32"
    sim, ts = runs[chosen]
    passes = element_pass(sim)
    base = build_simulator(mesh)
    base.step(u[:, 0])
    tb = time_steps(lambda k: baseline_step(base, u[:, k + 1]), n_base)
    # same steps -> same state (up to the linear tolerance) where both ran equally far
    check = build_simulator(mesh)
    check.step(u[:, 0])
    for k in range(n_base):
        check.step(u[:, k + 1])
    err = np.abs(check.state.x - base.state.x).max() / max(np.abs(base.state.x - mesh.nodes.ravel()).max(), 1e-30)
    per_backend = {b: {"ms": 1e3 * np.mean(t), "factorizations": sm.solver.stats.factorizations,
                       "cg_per_step": sm.solver.stats.cg_iterations / sm.solver.stats.solves}
                   for b, (sm, t) in runs.items()}
    return {"mesh": name, "dof": mesh.n_dof, "tets": len(mesh.tets), "mesh_s": t_mesh, "factorization": chosen,
            "eelrom_ms": 1e3 * np.mean(ts), "baseline_ms": 1e3 * np.mean(tb), "backends": per_backend,
            "steps": n_eelrom, "rel_diff": err, "pass": passes,
            "short_guess": {"ms": 1e3 * np.mean(t_short), "factorizations": short.solver.stats.factorizations,
                            "cg_per_step": short.solver.stats.cg_iterations / short.solver.stats.solves}, "moved_mm": float(np.abs(sim.state.x - mesh.nodes.ravel()).max())}


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--paper", action="store_true", help="also time one step on the paper-scale mesh")
    ap.add_argument("--meshes", default="tiny,quick,desktop")
    ap.add_argument("--mesh-store", default=None, help="eelrom store to keep the meshes in between runs")
    ap.add_argument("--paper-steps", type=int, default=20, help="steps timed at paper scale after the first")
    ap.add_argument("--paper-precision", default=Integrator().factor_precision,
                    choices=["double", "single"], help="factor precision at paper scale")
    ap.add_argument("--a-high", type=float, default=None,
                    help="A_H (kPa) of the trial-40 inputs (default: 10 on tiny's smooth chambers, "
                         f"{PAPER_A_HIGH} at paper scale, else 80)")
    ap.add_argument("--shared", action="store_true",
                    help="also the quick step beside a process that holds one core (needs MKL_NUM_THREADS unset)")
    ap.add_argument("--against", default=None, metavar="REV",
                    help="also time the default step of the working copy and of git revision REV on the same meshes and "
                         "inputs, each in child processes")
    args = ap.parse_args()
    print(f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()} cores, "
          f"python {platform.python_version()}")
    rows = []
    plan = {"tiny": (200, 20, 10.0), "quick": (200, 10, 80.0), "desktop": (60, 2, 80.0)}
    for name in [m for m in args.meshes.split(",") if m]:
        n_e, n_b, a_high = plan.get(name, (30, 2, 80.0))
        rows.append(bench_mesh(name, n_e, n_b, args.a_high or a_high, args.mesh_store))
        r = rows[-1]
        backends = "; ".join(f"{b} {v['ms']:.1f} ms ({v['factorizations']} factorizations, CG {v['cg_per_step']:.1f}"
                             f"/step)" for b, v in r["backends"].items())
        print(f"{r['mesh']:8s} {r['dof']:7d} DOF {r['tets']:7d} tets | {backends}, {r['steps']} steps | "
              f"baseline {r['baseline_ms']:9.1f} ms/step | eelrom (auto: {r['factorization']}) speed-up "
              f"{r['baseline_ms'] / r['eelrom_ms']:6.1f}x | state diff {r['rel_diff']:.1e} | mesh {r['mesh_s']:.1f} s",
              flush=True)
        g = r["short_guess"]
        print(f"{'':8s} CG start over 2 velocities instead of 12: {g['ms']:.1f} ms ({g['factorizations']} "
              f"factorizations, CG {g['cg_per_step']:.1f}/step)", flush=True)
        p = r["pass"]
        print(f"{'':8s} element pass (best of 10, after the timed steps, one thread): {p['projected']:.1f} ms with the "
              f"projected tangent (default; {p['projected_threads']:.1f} ms on the step's thread count, {p['threads']}), "
              f"{p['corotational']:.1f} ms with the corotational one, {p['forces']:.1f} ms forces alone; numpy "
              f"reference {p['numpy']:.1f} ms ({p['numpy'] / p['projected']:.0f}x)", flush=True)
        if args.against:
            print(f"{'':8s} {against(args.against, name, n_e, args.a_high or a_high, args.mesh_store)}", flush=True)
    if len(rows) >= 3:
        dof = np.log([r["dof"] for r in rows])
        ee = np.polyfit(dof, np.log([r["eelrom_ms"] for r in rows]), 1)[0]
        bb = np.polyfit(dof, np.log([r["baseline_ms"] for r in rows]), 1)[0]
        print(f"time-per-step scaling exponent (vs DOF): eelrom {ee:.2f}, baseline {bb:.2f}")
    if args.shared:
        print(shared("quick", 200, args.a_high or 80.0, args.mesh_store), flush=True)
    if args.paper:
        mesh, t_mesh = load_or_build("paper", args.mesh_store)
        print(f"paper mesh: {mesh.n_dof} DOF, {len(mesh.tets)} tets, meshed or loaded in {t_mesh:.0f} s", flush=True)
        sim = build_simulator(mesh, Material(), Integrator(factor_precision=args.paper_precision))
        n = args.paper_steps
        u = trial_inputs(40, args.a_high or PAPER_A_HIGH, Dataset(), n + 1, Integrator().dt)
        t0 = time.perf_counter()
        sim.step(u[:, 0])
        first = time.perf_counter() - t0
        ts = time_steps(lambda k: sim.step(u[:, k + 1]), n)
        st = sim.solver.stats
        peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2**20
        print(f"paper scale ({sim.solver.factorization}, {args.paper_precision} factor): first step (ordering + factorization) {first:.1f} s; "
              f"next {n} steps mean {ts.mean():.2f} s, median {np.median(ts):.2f} s "
              f"({st.factorizations} factorizations, CG {st.cg_iterations / st.solves:.1f}/step); "
              f"peak RSS {peak:.2f} GiB (goal: <= 1.5 s per step)", flush=True)
        if rows:
            names = ", ".join(r["mesh"] for r in rows) + ", paper"
            dof = np.log([r["dof"] for r in rows] + [mesh.n_dof])
            ee = np.polyfit(dof, np.log([r["eelrom_ms"] for r in rows] + [1e3 * ts.mean()]), 1)[0]
            print(f"time-per-step scaling exponent (vs DOF) over {names}: eelrom {ee:.2f} (mean steps; the "
                  f"paper-scale steps are its first from rest)", flush=True)
        if args.against:
            print(f"paper scale, steps 2-{n + 1} {against(args.against, 'paper', n, args.a_high or PAPER_A_HIGH, args.mesh_store)}")


if __name__ == "__main__":
    main()
