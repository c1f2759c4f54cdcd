"""The ``eelrom`` command line: parses arguments, loads the plan, calls :mod:`eelrom.stages`.

Every command works on a plan: the embedded quick plan unless PLAN (or ``--config``) names
a plan file (``pipelines/*.yaml``) or a building block for that command's stage
(``configs/<stage>/*.yaml``). ``--set key.path=value`` overrides one value; a key
whose first part is not a plan section is relative to the command's stage.
"""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Annotated, Optional

import numpy as np
import typer
from rich import box
from rich.console import Console
from rich.table import Table

from . import __version__
from .config import ConfigError, Plan, load_plan, one_rom_sets, package_data_dir
from .errors import EelromError
from .parallel import Executor, format_duration
from .store import ArtifactRef, ArtifactStore

app = typer.Typer(add_completion=False, no_args_is_help=True, pretty_exceptions_enable=False,
                  help="eelrom: FEM testbench, data-driven ROMs and reduced-order MPC for an eel-inspired soft robot.")
console = Console(stderr=True)
out = Console()

ConfigOpt = Annotated[Optional[Path], typer.Option("--config", "-c", help="plan YAML or name (the same as PLAN)")]
PlanArg = Annotated[Optional[Path], typer.Argument(help="plan YAML or name (default: the embedded quick plan)")]
SetOpt = Annotated[Optional[list[str]], typer.Option("--set", "-s", help="override: key.path=value (repeatable)")]
StoreOpt = Annotated[str, typer.Option("--store", help="artifact store: a directory, or object storage "
                                        "(s3://bucket/prefix)")]
ForceOpt = Annotated[bool, typer.Option("--force", help="recompute artifacts that are already complete")]
QuietOpt = Annotated[bool, typer.Option("--quiet", "-q", help="no progress bars or logs")]
SchedOpt = Annotated[Optional[str], typer.Option("--scheduler", help="Dask scheduler address, tcp://host:port")]
ExecOpt = Annotated[Optional[str], typer.Option("--executor", help="sequential | local | distributed")]
WorkersOpt = Annotated[Optional[int], typer.Option("--workers", help="local Dask worker processes")]

DEFAULT_STORE = "eelrom-store"


def _fail(exc: EelromError) -> None:
    from rich.markup import escape

    console.print(f"[bold red]error:[/] {escape(str(exc))}", highlight=False, soft_wrap=True)
    raise typer.Exit(exc.exit_code)


def _existing_store(store: str) -> ArtifactStore:
    """The store at ``store``, a directory that exists or object storage (commands that only read)."""
    from .errors import StoreIOError
    from .store.objects import is_url

    if is_url(store):
        return ArtifactStore(store)
    path = Path(store)
    if not path.exists():
        raise StoreIOError(f"the store {path} does not exist: run the plan first, or name the store of a run "
                           "with --store")
    if not path.is_dir():
        raise StoreIOError(f"the store {path} is a file, not a directory; name a store directory with --store")
    return ArtifactStore(path)


def _executor(plan: Plan, executor: str | None, workers: int | None, scheduler: str | None, quiet: bool) -> Executor:
    e = plan.execution
    return Executor(executor or e.executor, workers or e.workers, scheduler or e.scheduler, quiet=quiet)


def _stage_command(stage: str, config, sets, store, force, quiet, executor, workers, scheduler,
                   plan: Plan | None = None) -> None:
    from . import stages

    try:
        plan = plan or load_plan(config, sets, stage=stage)
        st = ArtifactStore(store)
        with _executor(plan, executor, workers, scheduler, quiet) as ex:
            summaries = stages.run_stage(stage, plan, st, ex, force=force, quiet=quiet)
    except EelromError as exc:
        _fail(exc)
    except KeyboardInterrupt:
        _interrupted()
    if not quiet:
        for s in summaries:
            out.print(str(s))
    if stage == "mesh" and not quiet:
        _print_mesh(plan, st)


def _print_mesh(plan: Plan, st: ArtifactStore) -> None:
    from . import stages

    art = st.open(stages.mesh_jobs(plan)[0].ref)
    s = art.attrs["summary"]
    if plan.mesh.robot is not None:
        from .mesh.robot_file import load_robot_file

        name = f"robot {load_robot_file(plan.mesh.robot).name}, {s['inputs']} inputs, {s['outputs']} outputs"
    else:
        name = plan.mesh.name
    out.print(f"mesh {art.ref.key} ({name}): {s['nodes']} nodes, {s['dof']} DOF, {s['tets']} tetrahedra "
              f"({', '.join(f'{k} {v}' for k, v in s['tets_per_region'].items())}), "
              f"{s['chamber_triangles']} chamber triangles"
              + ("" if s["quality_min"] is None else f"; quality (min SICN) min {s['quality_min']:.3f} "
                 f"mean {s['quality_mean']:.3f}, {s['quality_below_0.1']} below 0.1"), highlight=False)


@app.command()
def mesh(plan_file: PlanArg = None, config: ConfigOpt = None, set: SetOpt = None, store: StoreOpt = DEFAULT_STORE,
         force: ForceOpt = False,
         quiet: QuietOpt = False,
         preset: Annotated[Optional[str], typer.Option(help="tiny | quick | desktop | paper (configs/mesh/)")] = None,
         export: Annotated[Optional[Path], typer.Option(help="also write the mesh to this file (.vtu, .xdmf, .msh) via meshio")] = None,
         list_solids: Annotated[Optional[Path], typer.Option(
             "--list-solids", help="instead: list the solids of this CAD file (an assembly) by index, name, "
             "volume and bounding box in mm, as a robot file's solids: take them")] = None):
    """Mesh the plan's robot: the parametric eel, or the robot file that mesh.robot names."""
    if list_solids is not None:
        return _list_solids(list_solids)
    config = plan_file or config
    sets = list(set or [])
    if preset:
        if not (package_data_dir("configs") / "mesh" / f"{preset}.yaml").is_file():
            _fail(EelromError(f"mesh preset '{preset}' does not exist (tiny, quick, desktop, paper)"))
        sets.insert(0, f"mesh.base=mesh/{preset}")
    try:
        plan = load_plan(config, sets, stage="mesh")
    except EelromError as exc:
        _fail(exc)
    _stage_command("mesh", config, sets, store, force, quiet, "sequential", None, None, plan=plan)
    if export:
        from .stages.export import export_mesh

        try:
            export_mesh(plan, ArtifactStore(store), export)
        except EelromError as exc:
            _fail(exc)
        if not quiet:
            out.print(f"wrote {export}")


def _list_solids(path: Path) -> None:
    from .mesh.cad import list_solids
    from .mesh.robot_file import CAD_SUFFIXES

    if path.suffix.lower() not in CAD_SUFFIXES:
        _fail(EelromError(f"{path} is not a CAD file ({', '.join(CAD_SUFFIXES)})"))
    if not path.is_file():
        _fail(EelromError(f"{path} does not exist"))
    try:
        rows = list_solids(path)
    except EelromError as exc:
        _fail(exc)
    out.print(f"{path}: {len(rows)} solids (mm)", highlight=False)
    out.print(f"{'index':>5}  {'name':<24} {'volume':>12}  bounding box", highlight=False)
    for r in rows:
        box = ", ".join(f"{a:.4g}..{b:.4g}" for a, b in zip(r["min"], r["max"]))
        out.print(f"{r['index']:>5}  {r['name'] or '-':<24} {r['volume']:>12.6g}  {box}", highlight=False)


@app.command()
def simulate(plan_file: PlanArg = None, config: ConfigOpt = None, set: SetOpt = None, store: StoreOpt = DEFAULT_STORE,
             force: ForceOpt = False,
             quiet: QuietOpt = False, executor: ExecOpt = None, workers: WorkersOpt = None, scheduler: SchedOpt = None,
             trials: Annotated[Optional[str], typer.Option(help="comma-separated trial numbers (default: the plan's)")] = None):
    """Simulate the dataset trials of Table I with the full-order model."""
    config = plan_file or config
    sets = list(set or [])
    if trials:
        sets.append(f"simulate.run_trials=[{trials}]")
    _stage_command("simulate", config, sets, store, force, quiet, executor, workers, scheduler)


@app.command()
def train(plan_file: PlanArg = None, config: ConfigOpt = None, set: SetOpt = None, store: StoreOpt = DEFAULT_STORE,
          force: ForceOpt = False,
          quiet: QuietOpt = False, executor: ExecOpt = None, workers: WorkersOpt = None, scheduler: SchedOpt = None,
          method: Annotated[Optional[str], typer.Option(help="train one ROM: lopinf | dmdc | era")] = None,
          r: Annotated[Optional[int], typer.Option("--r", help="ROM state dimension (with --method)")] = None,
          trials: Annotated[Optional[str], typer.Option(help="training trials, e.g. 40,17,36 (with --method)")] = None):
    """Train reduced-order models (LOpInf, DMDc, ERA/OKID): the plan's sweep, or one ROM with --method."""
    try:
        sets = list(set or []) + one_rom_sets(method, r, trials)
    except ConfigError as exc:
        _fail(exc)
    _stage_command("train", plan_file or config, sets, store, force, quiet, executor, workers, scheduler)


@app.command()
def estimate(plan_file: PlanArg = None, config: ConfigOpt = None, set: SetOpt = None, store: StoreOpt = DEFAULT_STORE,
             force: ForceOpt = False,
             quiet: QuietOpt = False, executor: ExecOpt = None, workers: WorkersOpt = None, scheduler: SchedOpt = None):
    """Open- and closed-loop prediction error of every ROM on the trials it was not trained on."""
    config = plan_file or config
    from . import stages

    _stage_command("estimate", config, set, store, force, quiet, executor, workers, scheduler)
    if quiet:
        return
    plan = load_plan(config, set, stage="estimate")
    rows = stages.estimation_rows(plan, ArtifactStore(store))
    split = {part: {(s["method"], s["n_trials"], s["r"], s["law"]): s for s in stages.estimation_summary(rows, part)}
             for part in ("inside", "outside")}
    table = Table(title="e_y over the test trials", box=box.SIMPLE, caption="inside / outside: the test trials whose inputs lie in "
                  "the span of the ROM's training inputs, or not")
    for col in ("method", "trials", "r", "law", "e_y mean +- std", "inside (n)", "outside (n)"):
        table.add_column(col)

    def part(name, key):
        s = split[name].get(key)
        return "" if s is None else f"{s['mean']:.3g} ({s['count']})"

    for s in stages.estimation_summary(rows):
        key = (s["method"], s["n_trials"], s["r"], s["law"])
        table.add_row(s["method"], str(s["n_trials"]), str(s["r"]), s["law"],
                      f"{s['mean']:.3g} +- {s['std']:.2g}", part("inside", key), part("outside", key))
    out.print(table)


@app.command()
def control(plan_file: PlanArg = None, config: ConfigOpt = None, set: SetOpt = None, store: StoreOpt = DEFAULT_STORE,
            force: ForceOpt = False,
            quiet: QuietOpt = False, executor: ExecOpt = None, workers: WorkersOpt = None, scheduler: SchedOpt = None,
            ref: Annotated[Optional[str], typer.Option(
                "--ref", help="feasible | bio | physical (synthetic): the best-case controllers on these "
                "references only, instead of the plan's experiments")] = None):
    """Reduced-order MPC of the full-order robot tracking centerline references."""
    config = plan_file or config
    from . import stages

    sets = list(set or []) + ([f"control.reference={ref}", "control.experiments=[]"] if ref else [])
    _stage_command("control", config, sets, store, force, quiet, executor, workers, scheduler)
    if quiet:
        return
    plan = load_plan(config, sets, stage="control")
    st = ArtifactStore(store)
    table = Table(title="tracking error e_r (physical-robot references are synthetic, from the recipe)")
    for col in ("experiment", "controller", "reference", "e_r", "QP failures", "median solve ms", "robot"):
        table.add_column(col)
    for name, job in ((n, j) for n, runs in stages.control_experiments(plan) for j in runs):
        if not st.exists(job.ref):
            continue
        art = st.open(job.ref)
        c, rspec = art.attrs["controller"], art.attrs["reference_spec"]
        label = ", ".join(f"{k}={v}" for k, v in rspec.items() if k not in ("kind", "path", "sha256"))
        div, err = art.attrs.get("diverged_at"), art.attrs.get("controller_error")
        solve = "-" if err else f"{1e3 * float(np.nanmedian(art.load('solve_seconds'))):.2f}"
        state = f"no controller: {err}" if err else ("ok" if div is None else f"diverged at step {div}")
        table.add_row(name, f"{c['method']} r={c['r']} {c['trials']}", label, f"{art.attrs['e_r']:.3f}",
                      str(art.attrs["failures"]), solve, state)
    out.print(table)


@app.command()
def report(plan_file: PlanArg = None, config: ConfigOpt = None, set: SetOpt = None, store: StoreOpt = DEFAULT_STORE,
           out_dir: Annotated[Path, typer.Option("--out", help="report directory")] = Path("report"),
           force: Annotated[bool, typer.Option("--force", help="delete the report directory first")] = False,
           markdown: Annotated[Optional[Path], typer.Option(
               "--markdown", help="also write the results (paper vs eelrom, e_r per experiment, e_y) as "
               "Markdown to this file")] = None,
           quiet: QuietOpt = False):
    """Build the HTML report (index.html + figures) from the plan's complete artifacts."""
    config = plan_file or config
    import shutil

    from .report.build import build_report

    if force and (out_dir / "index.html").exists():
        shutil.rmtree(out_dir)
    try:
        plan = load_plan(config, set)
        index = build_report(plan, ArtifactStore(store), out_dir)
        if markdown:
            from .report.markdown import results_markdown

            markdown.write_text(results_markdown(plan, ArtifactStore(store)))
    except EelromError as exc:
        _fail(exc)
    if not quiet:
        out.print(f"report: {index.resolve()}" + (f"; results: {markdown.resolve()}" if markdown else ""))


@app.command()
def run(plan_file: Annotated[Optional[Path], typer.Argument(help="plan YAML or name (default: the embedded quick plan)")] = None,
        config: ConfigOpt = None, set: SetOpt = None, store: StoreOpt = DEFAULT_STORE, force: ForceOpt = False, quiet: QuietOpt = False,
        executor: ExecOpt = None, workers: WorkersOpt = None, scheduler: SchedOpt = None,
        report_dir: Annotated[Path, typer.Option("--out", help="report directory")] = Path("report"),
        report: Annotated[bool, typer.Option("--report/--no-report", help="build the report at the end (a batch "
                                             "job may leave it to `eelrom report`)")] = True):
    """Run a whole plan (mesh to report), skipping artifacts that are already complete."""
    from . import stages

    try:
        plan = load_plan(plan_file or config, set)
        st = ArtifactStore(store)
        with _executor(plan, executor, workers, scheduler, quiet) as ex:
            summaries = stages.run_plan(plan, st, ex, force=force, quiet=quiet)
    except EelromError as exc:
        _fail(exc)
    except KeyboardInterrupt:
        _interrupted()
    from .report.build import build_report

    index = build_report(plan, st, Path(report_dir)) if report else None
    if not quiet:
        for s in summaries:
            out.print(str(s))
        out.print(f"plan '{plan.name}' done; artifacts in {st.root}" + (f"; report: {index.resolve()}" if index else ""))


@app.command()
def status(plan_file: Annotated[Optional[Path], typer.Argument(help="plan YAML or name (default: the embedded quick plan)")] = None,
           config: ConfigOpt = None, set: SetOpt = None, store: StoreOpt = DEFAULT_STORE,
           quiet: Annotated[bool, typer.Option("--quiet", "-q", help="only the counts")] = False,
           artifacts: Annotated[bool, typer.Option("--artifacts", "-a", help="list every artifact with its key "
                                                   "instead of one row per stage")] = False):
    """Show per stage how many artifacts of a plan are complete, running or missing, and the time left.

    It changes nothing. Time left: each job's steps x the store's median seconds per step of its kind,
    over the workers."""
    from . import stages

    try:
        plan = load_plan(plan_file or config, set)
        st = _existing_store(store)
        rows = stages.plan_status(plan, st)
        workers = plan.execution.workers if plan.execution.executor == "local" else 1
        progress = None if quiet or artifacts else stages.stage_progress(plan, st, workers)
    except EelromError as exc:
        _fail(exc)
    from rich.markup import escape

    colors = {"complete": "green", "partial": "yellow", "missing": "red"}
    title = f"plan '{plan.name}' in {st.root}"
    if artifacts:
        table = Table(title=title, caption="took: the job's wall time in one worker; a control run is chosen "
                      "by its key or by --method/--r/--trial (export, serve, plant)")
        for col in ("stage", "key", "state", "took", "what"):
            table.add_column(col)
        for stage, key, state, what in rows:
            took = format_duration(stages.job_seconds(st.open(ArtifactRef(stage, key), verify=False))) \
                if state == "complete" else ""
            table.add_row(stage, key, f"[{colors.get(state, 'magenta')}]{escape(state)}[/]", took, escape(what))
        out.print(table)
    elif progress is not None:
        table = Table(title=title, box=box.SIMPLE, caption=f"partial: (how far each running job is); took: the "
                      f"complete jobs' wall time in one worker; left: the missing jobs' and the running jobs' "
                      f"part left, each its steps x the store's median seconds per step of its kind (the model "
                      f"that runs the longest first), / {workers} worker(s); ?: nothing of the kind measured yet")
        for col in ("stage", "complete", "partial", "missing", "took", "median", "left"):
            table.add_column(col, no_wrap=True)
        for p in progress:
            if p["invalid"]:
                table.add_row(p["stage"], f"[magenta]{escape(p['invalid'])}[/]", "", "", "", "", "")
                continue
            med, running, left = p["median_seconds"], p["running"], p["left_seconds"]
            left = "" if left == 0 else ("?" if left is None else format_duration(left))
            partial = str(p["partial"]) + (f" ({', '.join(f'{f:.0%}' for f in running)})" if running else "")
            table.add_row(p["stage"], str(p["complete"]), partial, str(p["missing"]),
                          format_duration(p["total_seconds"]), "" if med is None else format_duration(med), left)
        out.print(table)
    counts = {s: sum(1 for r in rows if r[2] == s) for s in colors}
    out.print(", ".join(f"{v} {k}" for k, v in counts.items()))
    peaks = [p["peak_rss_mb"] for p in progress or [] if p.get("peak_rss_mb")]
    if peaks:  # what a cluster worker needs (docs/cluster.md)
        out.print(f"a worker: 1 core (one thread), peak memory {max(peaks) / 1024:.2f} GB over the complete jobs; "
                  f"ask a queue for {_worker_memory_gb(max(peaks))} GB per worker")


def _worker_memory_gb(peak_mb: float) -> float:
    """Memory to ask a batch queue for per worker: the measured peak with half again as margin, in
    steps of 0.5 GB, at least 1 GB."""
    return max(1.0, np.ceil(1.5 * peak_mb / 512.0) / 2.0)


@app.command()
def verify(plan_file: Annotated[Optional[Path], typer.Argument(help="plan YAML or name; default: every artifact "
                                                                "in the store")] = None,
           config: ConfigOpt = None, set: SetOpt = None, store: StoreOpt = DEFAULT_STORE,
           remove: Annotated[bool, typer.Option("--remove", help="delete the damaged artifacts, so that the "
                                                "next run remakes them")] = False):
    """Check complete artifacts against their manifests (every file's size and checksum); list the damaged.

    Exits 1 when any is damaged (after --remove too), 0 when all are whole."""
    from rich.markup import escape

    from . import stages

    try:
        refs = None
        if plan_file or config:
            plan = load_plan(plan_file or config, set)
            refs = [j.ref for jobs in stages.plan_jobs(plan).values() for j in jobs]
        st = _existing_store(store)
        checked = [r for r in (st.complete_refs() if refs is None else refs) if st.exists(r)]
        bad = st.damaged(checked)
    except EelromError as exc:
        _fail(exc)
    for ref, problems in bad:
        action = "removed" if remove else "damaged"
        if remove:
            st.remove(ref)
        out.print(f"[red]{action}[/] {ref}: {escape('; '.join(problems[:3]))}"
                  + (f" (and {len(problems) - 3} more)" if len(problems) > 3 else ""), highlight=False)
    out.print(f"{len(checked) - len(bad)} of {len(checked)} complete artifacts in {st.root} are whole"
              + (f"; {len(bad)} damaged" + (" and removed: rerun the plan to remake them" if remove else
                                             ": `eelrom verify --remove` deletes them, a rerun remakes them")
                 if bad else ""))
    if bad:
        raise typer.Exit(1)


EXAMPLES = {"finger": "finger", "eel": "eel-cad", "eel-sofa": "eel-sofa"}  # name: its folder in examples/


@app.command()
def example(name: Annotated[str, typer.Argument(help="finger | eel | eel-sofa")],
            out_dir: Annotated[Path, typer.Argument(help="directory to write, e.g. examples/finger")],
            preset: Annotated[str, typer.Option(help="eel: the mesh preset its robot file uses (configs/mesh/)")] = "quick"):
    """Write an example robot and its plan into a folder: the finger's STEP parts with its robot file,
    the parametric eel as STEP parts (eel) or as a volume mesh and chamber STLs (eel-sofa) with
    theirs. `eelrom run DIR/plan.yaml` then runs it. A plan or robot file already there is kept."""
    import shutil

    from .mesh.examples import write_eel, write_finger, write_sofa

    if name not in EXAMPLES:
        _fail(ConfigError(f"example '{name}' does not exist ({', '.join(EXAMPLES)})"))
    source = package_data_dir("examples") / EXAMPLES[name]
    try:
        if name == "finger":
            written = write_finger(out_dir / "parts")
        else:
            plan = load_plan(None, [f"mesh.base=mesh/{preset}"])
            robot = write_eel(plan.mesh.geometry.params(), plan.mesh.params(), out_dir / "cad" if name == "eel-sofa" else out_dir)
            written = [write_sofa(robot, out_dir) if name == "eel-sofa" else robot]
        for src in sorted(source.glob("*.yaml")):
            dst = out_dir / src.name
            if dst.exists():
                out.print(f"kept {dst} (it exists)", highlight=False)
                continue
            shutil.copyfile(src, dst)
            written.append(dst)
    except EelromError as exc:
        _fail(exc)
    for path in written:
        out.print(f"wrote {path}", highlight=False)
    out.print(f"run it: eelrom run {out_dir / 'plan.yaml'}", highlight=False)


RunOpt = Annotated[Optional[str], typer.Option("--run", help="the control run's key (or its first characters; "
                                               "eelrom status -a lists them)")]
MethodOpt = Annotated[Optional[str], typer.Option("--method", help="choose the control run by its ROM's method")]
ROpt = Annotated[Optional[int], typer.Option("--r", help="... and its dimension")]
TrialOpt = Annotated[Optional[int], typer.Option("--trial", help="... and its feasible reference's trial")]
EndpointOpt = Annotated[str, typer.Option("--endpoint", help="ZeroMQ endpoint; the default listens on this "
                                          "machine only")]
TokenOpt = Annotated[Optional[str], typer.Option("--token", envvar="EELROM_TOKEN",
                                                 help="shared token every request must carry (or EELROM_TOKEN)")]


CpuOpt = Annotated[Optional[int], typer.Option("--cpu", help="run on this CPU core alone (one thread)")]
KeysOpt = Annotated[Optional[Path], typer.Option("--keys", help="CURVE key folder (eelrom serve --keygen DIR): "
                                                 "serve uses server.key_secret and answers only the plants whose "
                                                 "*.key it holds; plant uses client.key_secret and server.key")]


def _one_core(cpu: int | None) -> None:
    """One BLAS/MKL thread (a control period is too short to share), pinned to ``cpu`` if given."""
    import os

    from threadpoolctl import threadpool_limits

    for k in ("MKL_NUM_THREADS", "OMP_NUM_THREADS"):
        os.environ.setdefault(k, "1")
    threadpool_limits(1)
    if cpu is not None:
        try:
            os.sched_setaffinity(0, {cpu})
        except (OSError, AttributeError) as exc:
            raise ConfigError(f"--cpu {cpu}: cannot run on that core ({exc})") from None


def _control_run(plan_file, set, store, run, method, r, trial):
    from . import stages

    plan = load_plan(plan_file, set)
    st = _existing_store(store)
    return st, stages.select_control_run(plan, run, method, r, trial)


@app.command()
def serve(plan_file: PlanArg = None, config: ConfigOpt = None, set: SetOpt = None, store: StoreOpt = DEFAULT_STORE, run: RunOpt = None,
          method: MethodOpt = None, r: ROpt = None, trial: TrialOpt = None,
          endpoint: EndpointOpt = "tcp://127.0.0.1:5555", token: TokenOpt = None, keys: KeysOpt = None,
          keygen: Annotated[Optional[Path], typer.Option("--keygen", help="write a new server and plant key pair "
                                                         "into this folder and exit")] = None,
          insecure: Annotated[bool, typer.Option("--insecure", help="serve in plain text on an endpoint other "
                                                 "machines can reach")] = False,
          silence: Annotated[float, typer.Option(help="seconds without a measurement before the plant "
                                                 "counts as silent")] = 0.5,
          cpu: CpuOpt = None, quiet: QuietOpt = False):
    """Serve a control run's controller (ROM, observer, MPC, reference) to a plant in another process:
    measurements in, inputs out, over ZeroMQ (docs/remote.md). Needs the run's ROM in the store.
    Beyond this machine it needs CURVE keys (--keys) or --insecure."""
    plan_file = plan_file or config
    from .remote.security import check_endpoint, make_keys, server_keys
    from .remote.server import ControllerServer, bind, serve as serve_forever
    from .stages import deployed_controller

    server = None
    try:
        if keygen is not None:
            for path in make_keys(keygen):
                out.print(f"wrote {path}", highlight=False)
            out.print(f"the server uses --keys {keygen}; a plant needs client.key_secret and server.key "
                      "(never give it server.key_secret)", highlight=False)
            return
        curve = None if keys is None else server_keys(keys)
        check_endpoint(endpoint, curve, insecure)
        _one_core(cpu)
        st, job = _control_run(plan_file, set, store, run, method, r, trial)
        log = (lambda s: None) if quiet else (lambda s: console.print(s, highlight=False, soft_wrap=True))
        controller = deployed_controller(st, job, log)
        server = ControllerServer(controller, token=token, silence=silence, log=log)
        listener = bind(endpoint, curve, insecure)  # a busy port is one sentence before anything says "serving"
        if not quiet:
            c = job.config["controller"]
            console.print(f"serving {c['method']} r={c['r']} (run {job.ref.key}, T = {controller.mpc.T}, "
                          f"dt = {controller.dt:g} s) at {listener.endpoint}"
                          f"{' with CURVE keys' if curve else ''}; Ctrl-C stops", highlight=False)
        serve_forever(server, listener)
    except EelromError as exc:
        _fail(exc)
    except KeyboardInterrupt:
        console.print(f"stopped after {server.stats.measurements if server else 0} measurements", highlight=False)
        raise typer.Exit(130)


@app.command()
def plant(plan_file: PlanArg = None, config: ConfigOpt = None, set: SetOpt = None, store: StoreOpt = DEFAULT_STORE, run: RunOpt = None,
          method: MethodOpt = None, r: ROpt = None, trial: TrialOpt = None,
          endpoint: EndpointOpt = "tcp://127.0.0.1:5555", token: TokenOpt = None, keys: KeysOpt = None,
          steps: Annotated[Optional[int], typer.Option(help="ticks to run (default: the run's steps)")] = None,
          pace: Annotated[bool, typer.Option(help="tick in real time at dt (--no-pace: back to back)")] = True,
          timeout: Annotated[float, typer.Option(help="seconds to wait for each input")] = 1.0,
          connect: Annotated[float, typer.Option(help="seconds to wait for the controller at the start")] = 60.0,
          log: Annotated[Optional[Path], typer.Option(help="write the run's record to this NPZ file")] = None,
          cpu: CpuOpt = None, quiet: QuietOpt = False):
    """Run a control run's FEM robot as a plant in real time against `eelrom serve`: outputs out,
    inputs in, with the round trip and every missed deadline recorded."""
    plan_file = plan_file or config
    from .remote.client import Client
    from .remote.plant import run_paced
    from .stages import measured_plant

    try:
        _one_core(cpu)
        st, job = _control_run(plan_file, set, store, run, method, r, trial)
        fem, dt = measured_plant(st, job)
        from .remote.security import client_keys

        client = Client(endpoint, token=token, timeout=timeout, keys=None if keys is None else client_keys(keys))
        record = run_paced(fem, client, steps or job.config["mpc"]["steps"], dt, pace=pace, connect_seconds=connect)
        client.close()
    except EelromError as exc:
        _fail(exc)
    except KeyboardInterrupt:
        _interrupted()
    if log is not None:
        np.savez(log, **{k: v for k, v in vars(record).items() if isinstance(v, np.ndarray)})
    if not quiet:
        s = record.summary()
        out.print(f"{s['steps']} steps: round trip median {s['round_trip_ms_median']:.2f} ms, p99 "
                  f"{s['round_trip_ms_p99']:.2f} ms; {s['missed']} missed deadlines, {s['overruns']} overruns "
                  f"(plant step median {s['plant_step_ms_median']:.1f} ms), {s['safe']} safe inputs"
                  + (f"; diverged at step {record.diverged_at}" if record.diverged_at is not None else ""),
                  highlight=False)


@app.command("import")
def import_(plan_file: PlanArg = None, config: ConfigOpt = None, set: SetOpt = None, store: StoreOpt = DEFAULT_STORE,
            force: ForceOpt = False,
            quiet: QuietOpt = False):
    """Read the plan's recorded trials (simulate.recorded: NPZ, HDF5 or CSV files) into trial artifacts,
    checked, so that train and estimate run on them (docs/recorded-data.md)."""
    config = plan_file or config
    try:
        plan = load_plan(config, set)
        if not plan.simulate.recorded:
            raise ConfigError(f"plan '{plan.name}' simulates its trials (no simulate.recorded); eelrom simulate "
                              "makes them")
        from .stages.jobs import recorded_shape

        recorded_shape(plan)  # every file reads, with the same inputs and outputs, before any is written
    except EelromError as exc:
        _fail(exc)
    _stage_command("simulate", None, None, store, force, quiet, "sequential", None, None, plan=plan)


@app.command()
def export(out_file: Annotated[Path, typer.Argument(help="file to write: .npz, .h5, .csv (a recording) or "
                                                   ".xdmf (a trial's deforming mesh)")],
           plan_file: PlanArg = None, config: ConfigOpt = None, set: SetOpt = None,
           store: StoreOpt = DEFAULT_STORE,
           trial: Annotated[Optional[int], typer.Option(help="the dataset trial to write; with a control run's "
                                                        "--method or --r: its feasible reference's trial")] = None,
           run: RunOpt = None, method: MethodOpt = None, r: ROpt = None,
           rom: Annotated[bool, typer.Option("--rom", help="write the control run's ROM as its controller uses it "
                                             "(NPZ: A, B, C, D, dt, neutral_output)")] = False,
           quiet: QuietOpt = False):
    """Write a trial (--trial N) or a closed-loop run (--run KEY, or --method/--r/--trial) in the formats
    eelrom import reads, with the run's reference; a run's ROM (--rom); or a trial's deforming mesh with
    its chamber pressures as an XDMF time series for ParaView."""
    config = plan_file or config
    from . import stages
    from .stages.export import export_controller_rom, export_run, export_trial

    try:
        plan = load_plan(config, set)
        st = _existing_store(store)
        a_run = run is not None or method is not None or r is not None or rom
        if not a_run and trial is None:
            raise ConfigError("give a trial (--trial N) or a control run (--run KEY, or --method/--r/--trial)")
        if not a_run:
            if trial not in plan.simulate.trial_numbers:
                raise ConfigError(f"trial {trial} is not in plan '{plan.name}''s dataset")
            path = export_trial(st, stages.trial_job(plan, trial), out_file)
        else:
            job = stages.select_control_run(plan, run, method, r, trial)
            path = (export_controller_rom if rom else export_run)(st, job, out_file)
    except EelromError as exc:
        _fail(exc)
    if not quiet:
        out.print(f"wrote {path}", highlight=False)


@app.callback(invoke_without_command=True)
def _main(version: Annotated[bool, typer.Option("--version", help="print the version and exit")] = False):
    if version:
        out.print(f"eelrom {__version__}")
        raise typer.Exit(0)


def main() -> None:
    """The ``eelrom`` entry point: the typer app, with the operating system's errors as one line."""
    from .errors import describe_os_error

    try:
        app()
    except OSError as exc:
        console.print(f"[bold red]error:[/] {describe_os_error(exc)}; complete artifacts are kept",
                      highlight=False, soft_wrap=True)
        sys.exit(1)


def _interrupted() -> None:
    """Ctrl-C in a long command: one line, exit 130 (a writer removes its partial artifact as it unwinds)."""
    console.print("interrupted: complete artifacts are kept and partial ones are never read; the same command "
                  "resumes", highlight=False, soft_wrap=True)
    raise typer.Exit(130)


if __name__ == "__main__":  # pragma: no cover
    main()
