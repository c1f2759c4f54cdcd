"""Running a plan's jobs through an executor, and what is complete, running or missing."""

from __future__ import annotations

import time
from pathlib import Path
from dataclasses import dataclass, field

import numpy as np

from ..config import Plan
from ..errors import EelromError, StoreIOError, describe_os_error
from ..parallel import Executor
from ..store import Artifact, ArtifactRef, ArtifactStore
from .control_runs import make_control_run
from .cost import CostModel
from .jobs import Job, available_stages, describe_job, mesh_jobs, stage_jobs, train_jobs
from .train_estimate import make_estimate, make_estimate_table, make_pod, make_rom
from .mesh_simulate import make_calibration, make_mesh, make_trial


@dataclass
class RunSummary:
    stage: str
    computed: list[str] = field(default_factory=list)
    skipped: list[str] = field(default_factory=list)

    def __str__(self) -> str:
        return f"{self.stage}: {len(self.computed)} computed, {len(self.skipped)} already complete"


#: stage -> the function that makes one of its artifacts, ``(store, job, force, log) -> None``
RUNNERS = {"mesh": make_mesh, "calibration": make_calibration, "simulate": make_trial, "pod": make_pod,
           "train": make_rom, "estimate": make_estimate, "estimate_table": make_estimate_table,
           "check": make_control_run, "control": make_control_run}


def execute_job(store_root: str, job: Job, force: bool, quiet: bool = True) -> str:
    """Make one artifact unless it is complete; returns 'computed' or 'skipped'. Runs on workers."""
    store = ArtifactStore(store_root)
    if store.exists(job.ref) and not force:
        return "skipped"
    for name, ref in job.upstream.items():
        if not store.exists(ref):
            store.open(ref)  # raises a MissingArtifactError naming the command
    store.job_started = time.time()
    try:
        RUNNERS[job.ref.stage](store, job, force, (lambda s: None) if quiet else print)
    except InterruptedError:  # Ctrl-C inside a system call some library does not retry: still Ctrl-C
        raise KeyboardInterrupt from None
    except SystemError as exc:
        # Ctrl-C inside a compiled kernel's call back into Python (numba unpickling a constant)
        # comes out as a SystemError caused by the KeyboardInterrupt: still Ctrl-C
        if _caused_by_interrupt(exc):
            raise KeyboardInterrupt from None
        raise
    except OSError as exc:
        raise StoreIOError(f"writing {job.ref.stage} artifact {job.ref.key} failed: {describe_os_error(exc)}; "
                           f"the complete artifacts in {store.root} are kept and the partial one was "
                           f"removed") from None
    return "computed"


def _caused_by_interrupt(exc: BaseException) -> bool:
    """True if a KeyboardInterrupt is among ``exc``'s causes or contexts."""
    seen = set()
    while exc is not None and id(exc) not in seen:
        if isinstance(exc, KeyboardInterrupt):
            return True
        seen.add(id(exc))
        exc = exc.__cause__ or exc.__context__
    return False


def run_jobs(store: ArtifactStore, jobs: list[Job], executor: Executor, force: bool, description: str,
             quiet: bool, order: str = "cost") -> RunSummary:
    """Make the ``jobs`` not yet complete (all with ``force``) through ``executor``, longest first
    (:class:`~eelrom.stages.cost.CostModel`) unless ``order`` is "plan".

    Returns
    -------
    RunSummary
    """
    summary = RunSummary(jobs[0].ref.stage if jobs else description)
    todo = [j for j in jobs if force or not store.exists(j.ref)]
    summary.skipped = [j.ref.key for j in jobs if j not in todo]
    if len(todo) > 1 and order == "cost":
        todo = CostModel(store, [todo[0].ref.stage]).order(todo)
    if todo:
        store.create()
        if isinstance(store.root, Path):  # object storage is reached by URL, not a shared mount
            executor.check_shared_path(store.root)
        results = executor.map(execute_job, [(str(store.root), j, force, quiet or executor.kind != "sequential")
                                             for j in todo], description)
        summary.computed = [j.ref.key for j, r in zip(todo, results) if r == "computed"]
        summary.skipped += [j.ref.key for j, r in zip(todo, results) if r == "skipped"]
    return summary


def run_stage(stage: str, plan: Plan, store: ArtifactStore, executor: Executor, force: bool = False,
              quiet: bool = False) -> list[RunSummary]:
    """Run one CLI stage; its upstream artifacts must exist (the error names the command that makes them)."""
    jobs = stage_jobs(plan, stage)
    labels = {"mesh": "mesh", "calibration": "calibration", "simulate": "trials", "pod": "POD bases",
              "train": "ROMs", "estimate": "estimation", "estimate_table": "table",
              "check": "checks on the nominal robot", "control": "control runs"}
    if stage == "simulate":
        _require(store, mesh_jobs(plan))
    if stage in ("train", "control"):
        needed = {r.key: r for j in jobs["pod"] + jobs["train"] for r in j.upstream.values() if r.stage == "simulate"}
        _require_refs(store, list(needed.values()))
    if stage == "estimate":
        _require(store, train_jobs(plan)[1])
    out = []
    for name, group in jobs.items():
        if group or name == stage:
            # `control --force` reruns the loops and checks, not the ROMs they use
            out.append(run_jobs(store, group, executor, force and (stage != "control" or name in ("check", "control")),
                                labels[name], quiet, plan.execution.order))
    return out


def _require(store: ArtifactStore, jobs: list[Job]) -> None:
    _require_refs(store, [j.ref for j in jobs])


def _require_refs(store: ArtifactStore, refs: list[ArtifactRef]) -> None:
    for ref in refs:
        store.open(ref)


def run_plan(plan: Plan, store: ArtifactStore, executor: Executor, force: bool = False,
             quiet: bool = False) -> list[RunSummary]:
    out = []
    for stage in available_stages():
        out += run_stage(stage, plan, store, executor, force, quiet)
    return out


def job_seconds(art: Artifact) -> float:
    """Wall time (s) of the job that made ``art``.

    ``meta.seconds`` spans the whole job since eelrom sets ``store.job_started``; earlier
    artifacts timed only their writing there, so the stage's own timers (a control
    run's ``loop_seconds``, a trial's ``simulate_seconds``, a fit's ``train_seconds``)
    count where larger.
    """
    meta = art.attrs.get("meta", {})
    return max(float(meta.get(k) or 0.0) for k in ("seconds", "loop_seconds", "simulate_seconds", "train_seconds"))


def stage_progress(plan: Plan, store: ArtifactStore, workers: int = 1) -> list[dict]:
    """Per artifact kind of the plan, in pipeline order: counts of complete, partial and missing
    artifacts, the job seconds of the complete ones (total and median), the machines that made
    them (``machines``, a set of 'host (N CPUs, platform)'), the largest peak memory (MB) a process
    reached while making one of them (``peak_rss_mb``, None where none recorded it), ``running``: the fraction done of
    each partial artifact whose job records its progress (sorted), and ``left_seconds``: the
    expected seconds of the missing jobs and of the running jobs' part left
    (:class:`~eelrom.stages.cost.CostModel`, the model that orders them), over ``workers``; None
    when the store has no measurement of the kind yet, 0 when nothing is left.

    Returns
    -------
    list of dict
    """
    jobs = {(j.ref.stage, j.ref.key): j for j in _plan_jobs(plan)}
    model = CostModel(store, sorted({stage for stage, _ in jobs}))
    out: dict[str, dict] = {}
    for name, key, state, _ in plan_status(plan, store):
        row = out.setdefault(name, {"stage": name, "complete": 0, "partial": 0, "missing": 0, "seconds": [],
                                    "running": [], "invalid": "", "machines": set(), "left": [],
                                    "peak_rss_mb": None})
        if state.startswith("invalid"):
            row["invalid"] = state
            continue
        row[state] += 1
        ref = ArtifactRef(name, key)
        if state == "complete":
            art = store.open(ref)
            row["seconds"].append(job_seconds(art))
            meta = art.attrs.get("meta", {})
            m = meta.get("machine") or {}
            row["machines"].add(f"{m.get('host', '?')} ({m.get('cpus', '?')} CPUs, {m.get('platform', '?')})")
            if meta.get("peak_rss_mb") is not None:
                row["peak_rss_mb"] = max(row["peak_rss_mb"] or 0.0, float(meta["peak_rss_mb"]))
            continue
        done = store.progress(ref) if state == "partial" else None
        if done is not None:
            row["running"].append(done)
        job = jobs.get((name, key))
        expected = None if job is None else model.seconds(job)
        row["left"].append(None if expected is None else expected * (1.0 - (done or 0.0)))
    for row in out.values():
        row["running"].sort()
        secs, left = row.pop("seconds"), row.pop("left")
        row["total_seconds"] = float(np.sum(secs)) if secs else 0.0
        row["median_seconds"] = float(np.median(secs)) if secs else None
        row["left_seconds"] = 0.0 if not left else (None if None in left else sum(left) / max(workers, 1))
    return list(out.values())


def _plan_jobs(plan: Plan) -> list[Job]:
    """Every job of the plan that can be formed (a stage that cannot is left out)."""
    out = []
    for stage in available_stages():
        try:
            out += [j for jobs in stage_jobs(plan, stage).values() for j in jobs]
        except EelromError:
            continue
    return out


def plan_status(plan: Plan, store: ArtifactStore) -> list[tuple[str, str, str, str]]:
    """(stage, key, state, what) for every artifact of the plan; state: complete | partial | missing;
    what: :func:`describe_job`'s words for it.

    A stage whose jobs cannot be formed (e.g. its sweep needs trials the dataset lacks)
    gets one row with key '-' and the reason, so status always answers.
    """
    rows, seen = [], set()
    for stage in available_stages():
        try:
            groups = stage_jobs(plan, stage)
        except EelromError as exc:
            rows.append((stage, "-", f"invalid: {exc}", ""))
            continue
        for name, jobs in groups.items():
            for j in jobs:
                if j.ref in seen:
                    continue
                seen.add(j.ref)
                state = "complete" if store.exists(j.ref) else ("partial" if store.partial(j.ref) else "missing")
                rows.append((name, j.ref.key, state, describe_job(j)))
    return rows
