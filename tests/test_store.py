"""Artifact store: atomic completion, resume, parallel equivalence, xarray compatibility."""

import os
import platform
import re
import shutil
import signal
import socket
import time

import numpy as np
import pytest

from conftest import ROOT, run_cli
from eelrom import stages
from eelrom.config import load_plan
from eelrom.errors import MissingArtifactError
from eelrom.parallel import Executor
from eelrom.store import ArtifactRef, ArtifactStore

TINY = str(ROOT / "pipelines" / "tiny.yaml")


def _plan(*sets):
    return load_plan(TINY, list(sets))


def _copy_store(src, dst):
    shutil.copytree(src, dst)
    return ArtifactStore(dst)


def test_writer_is_atomic_and_exception_leaves_nothing(tmp_path):
    store = ArtifactStore(tmp_path)
    ref = ArtifactRef("demo", "abc", "eelrom demo")
    with pytest.raises(RuntimeError, match="boom"):
        with store.writer(ref, config={"a": 1}) as w:
            w.write("x", np.arange(5.0), ("i",))
            raise RuntimeError("boom")
    assert not store.exists(ref) and not store.partial(ref) and not store.path(ref).exists()
    with store.writer(ref, config={"a": 1}) as w:
        w.write("x", np.arange(5.0), ("i",))
    art = store.open(ref)
    assert np.array_equal(art.load("x"), np.arange(5.0))
    assert art.meta["eelrom_version"] and art.meta["machine"]["host"] and art.config == {"a": 1}


def test_missing_artifact_names_stage_and_command(tmp_path):
    with pytest.raises(MissingArtifactError, match="mesh artifact .* does not exist.*eelrom mesh"):
        ArtifactStore(tmp_path).open(ArtifactRef("mesh", "0123", "eelrom mesh"))


def test_simulate_without_mesh_is_a_clear_error(tmp_path):
    r = run_cli("simulate", "--config", TINY, "--store", str(tmp_path / "s"), "--quiet")
    assert r.returncode == 1
    assert "mesh artifact" in r.stderr and "eelrom mesh" in r.stderr and "Traceback" not in r.stderr


def test_sigkill_mid_write_leaves_nothing_complete_and_rerun_completes(tmp_path, tiny_mesh_store):
    root = tmp_path / "s"
    store = _copy_store(tiny_mesh_store, root)
    sets = ["--set", "simulate.steps=2000", "--set", "simulate.run_trials=[40]"]
    plan = _plan("simulate.steps=2000", "simulate.run_trials=[40]")
    ref = stages.stage_jobs(plan, "simulate")["simulate"][0].ref
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    import subprocess
    import sys

    proc = subprocess.Popen([sys.executable, "-m", "eelrom.cli", "simulate", "--config", TINY, *sets,
                             "--store", str(root), "--quiet"], env=env)
    deadline = time.time() + 120
    while time.time() < deadline and not (store.partial(ref) and any(store.partial(ref)[0].rglob("c/*"))):
        time.sleep(0.2)  # wait until state chunks are being written
    assert store.partial(ref), "the simulation never started writing"
    deadline = time.time() + 60
    while time.time() < deadline and not store.progress(ref):
        time.sleep(0.2)
    frac = store.progress(ref)
    assert frac is not None and 0 < frac < 1, "a running trial records how far it is"
    running = {p["stage"]: p for p in stages.stage_progress(plan, store)}["simulate"]["running"]
    assert running and 0 < running[0] < 1
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    assert not store.exists(ref)
    status = dict(((stage, key), state) for stage, key, state, _ in stages.plan_status(plan, store))
    assert status[("simulate", ref.key)] == "partial"
    assert store.progress(ref) is None, "a dead writer's progress is not reported as running"
    with pytest.raises(MissingArtifactError, match="incomplete"):
        store.open(ref)
    # rerun with a short trial of the same identity is not possible (the key differs), so rerun the same
    r = run_cli("simulate", "--config", TINY, "--set", "simulate.steps=30", "--store", str(root), "--quiet")
    assert r.returncode == 0, r.stderr
    with Executor(quiet=True) as ex:
        s = stages.run_stage("simulate", plan, store, ex, quiet=True)
    assert store.exists(ref) and s[-1].computed == [ref.key]
    assert not store.partial(ref), "stale temporaries of dead writers are removed"
    assert np.isfinite(store.open(ref).load("states")).all()
    assert not (store.path(ref) / "progress.json").exists(), "a complete artifact keeps no progress record"


def test_interrupted_sweep_computes_only_the_rest(tmp_path, tiny_mesh_store, monkeypatch):
    store = _copy_store(tiny_mesh_store, tmp_path / "s")
    plan = _plan("simulate.steps=3", "simulate.run_trials=[1,2,3,4,5]")
    real = stages.RUNNERS["simulate"]
    calls = []

    def flaky(store_, job, force, log):
        if len(calls) == 2:
            raise KeyboardInterrupt  # the user hits ctrl-c during the third point
        calls.append(job.config["trial"])
        real(store_, job, force, log)

    monkeypatch.setitem(stages.RUNNERS, "simulate", flaky)
    with Executor(quiet=True) as ex, pytest.raises(KeyboardInterrupt):
        stages.run_stage("simulate", plan, store, ex, quiet=True)
    assert calls == [1, 2]
    monkeypatch.setitem(stages.RUNNERS, "simulate", lambda s, j, f, l: (calls.append(j.config["trial"]), real(s, j, f, l)))
    with Executor(quiet=True) as ex:
        summary = stages.run_stage("simulate", plan, store, ex, quiet=True)[-1]
    assert calls == [1, 2, 3, 4, 5]
    assert len(summary.computed) == 3 and len(summary.skipped) == 2
    with Executor(quiet=True) as ex:
        again = stages.run_stage("simulate", plan, store, ex, quiet=True)[-1]
    assert again.computed == [] and len(again.skipped) == 5
    with Executor(quiet=True) as ex:
        forced = stages.run_stage("simulate", plan, store, ex, force=True, quiet=True)[-1]
    assert len(forced.computed) == 5


def _worker_environ():
    import os

    return {k: os.environ.get(k) for k in ("MKL_NUM_THREADS", "MALLOC_TRIM_THRESHOLD_")}


def test_sequential_and_dask_local_cluster_give_identical_artifacts(tmp_path, tiny_mesh_store):
    # SuperLU: PARDISO's multithreaded factorization differs in the last bits with the thread count
    # (2 threads in this process, 1 per Dask worker; measured 1e-10 relative on the quick mesh)
    plan = _plan("simulate.steps=4", "simulate.run_trials=[40,17,36]", "simulate.integrator.factorization=superlu")
    a = _copy_store(tiny_mesh_store, tmp_path / "a")
    b = _copy_store(tiny_mesh_store, tmp_path / "b")
    with Executor("sequential", quiet=True) as ex:
        stages.run_stage("simulate", plan, a, ex, quiet=True)
    with Executor("local", workers=2, quiet=True) as ex:
        stages.run_stage("simulate", plan, b, ex, quiet=True)
        # one BLAS thread per worker, and glibc's malloc without Dask's trim threshold (see WORKER_ENVIRON)
        seen = ex.map(_worker_environ, [(), ()])
    assert all(e["MKL_NUM_THREADS"] == "1" and e["MALLOC_TRIM_THRESHOLD_"] is None for e in seen)
    for job in stages.stage_jobs(plan, "simulate")["simulate"]:
        ra, rb = a.open(job.ref), b.open(job.ref)
        for name in ("states", "inputs", "outputs", "neutral_state"):
            assert np.array_equal(ra.load(name), rb.load(name)), name
        assert ra.config == rb.config


def test_artifacts_open_in_xarray(tmp_path, tiny_mesh_store):
    import xarray as xr
    store = _copy_store(tiny_mesh_store, tmp_path / "s")
    plan = _plan("simulate.steps=2", "simulate.run_trials=[40]")
    with Executor(quiet=True) as ex:
        stages.run_stage("simulate", plan, store, ex, quiet=True)
    ref = stages.stage_jobs(plan, "simulate")["simulate"][0].ref
    ds = xr.open_zarr(store.path(ref), consolidated=False)
    assert ds["states"].dims == ("dof", "time") and ds["outputs"].dims == ("output", "time")
    assert ds.sizes["time"] == 3 and ds.sizes["output"] == 40
    mesh = xr.open_zarr(store.path(stages.mesh_jobs(plan)[0].ref), consolidated=False)
    assert mesh["tets"].dims == ("tet", "vertex")


def test_status_lists_every_artifact(tmp_path, tiny_mesh_store):
    store = _copy_store(tiny_mesh_store, tmp_path / "s")
    r = run_cli("status", TINY, "--store", str(store.root), "--artifacts")
    assert r.returncode == 0, r.stderr
    assert "mesh" in r.stdout and "complete" in r.stdout and "missing" in r.stdout
    mesh_key = stages.mesh_jobs(_plan())[0].ref.key
    assert mesh_key in r.stdout
    mesh_row = next(line for line in r.stdout.splitlines() if mesh_key in line)
    assert re.search(r"\d+(\.\d+)? (s|min|h)", mesh_row)  # the complete mesh's job time


def test_status_summarizes_each_stage(tmp_path, tiny_mesh_store):
    store = _copy_store(tiny_mesh_store, tmp_path / "s")
    progress = {p["stage"]: p for p in stages.stage_progress(_plan(), store)}
    assert progress["mesh"]["complete"] == 1 and progress["mesh"]["missing"] == 0
    assert progress["mesh"]["machines"] == {f"{socket.gethostname()} ({os.cpu_count()} CPUs, {platform.platform()})"}
    assert progress["simulate"] == {"stage": "simulate", "complete": 0, "partial": 0, "missing": 2, "running": [],
                                    "invalid": "", "total_seconds": 0.0, "median_seconds": None, "machines": set(),
                                    "left_seconds": None, "peak_rss_mb": None}
    r = run_cli("status", TINY, "--store", str(store.root))
    assert r.returncode == 0, r.stderr
    line = next(x for x in r.stdout.splitlines() if x.strip().startswith("simulate"))
    assert line.split()[1:4] == ["0", "0", "2"] and line.split()[-1] == "?"  # no timing yet to estimate from
    assert stages.mesh_jobs(_plan())[0].ref.key not in r.stdout


def test_jobs_run_longest_first_by_the_stores_seconds_per_step(tmp_path):
    from eelrom.stages import Job
    from eelrom.stages.cost import CostModel

    store = ArtifactStore(tmp_path)

    def control(key, method, steps, seconds=None, mesh="m1"):
        job = Job(ArtifactRef("control", key), {"controller": {"method": method, "r": 4}, "mpc": {"steps": steps}},
                  {"mesh": ArtifactRef("mesh", mesh)})
        if seconds is not None:  # a complete run that took ``seconds``
            store.job_started = time.time() - seconds
            with store.writer(job.ref, config=job.config, upstream={"mesh": mesh}) as w:
                w.attrs["meta"] = {"loop_seconds": seconds}
        return job

    control("old-era", "era", 1000, 10.0)  # 10 ms per step
    control("old-lopinf", "lopinf", 1000, 40.0)  # 40 ms per step
    control("other-mesh", "lopinf", 1000, 400.0, mesh="m2")
    era, lopinf, dmdc = control("era", "era", 1000), control("lopinf", "lopinf", 500), control("dmdc", "dmdc", 600)
    model = CostModel(store, ["control"])
    # each recorded time is the writer's wall time since job_started: the seconds above plus the write
    assert model.seconds(era) == pytest.approx(10.0, abs=0.2) and model.seconds(lopinf) == pytest.approx(20.0, abs=0.2)
    # dmdc has no run of its own: the median rate of runs on its mesh, (10 + 40) / 2 ms per step
    assert model.seconds(dmdc) == pytest.approx(0.025 * 600, abs=0.2)
    assert [j.ref.key for j in model.order([era, lopinf, dmdc])] == ["lopinf", "dmdc", "era"]
    unmeasured = CostModel(ArtifactStore(tmp_path / "empty"), ["control"])
    assert [j.ref.key for j in unmeasured.order([lopinf, dmdc, era])] == ["era", "dmdc", "lopinf"]  # by steps


def test_an_artifact_records_its_whole_job_time(tmp_path, monkeypatch):
    store = ArtifactStore(tmp_path)
    ref = ArtifactRef("demo", "slow", "eelrom demo")

    def slow_runner(st, job, force, log):  # computes first, then writes: the write alone takes milliseconds
        time.sleep(0.3)
        with st.writer(job.ref, config=job.config) as w:
            w.write("x", np.zeros(2), ("i",))

    monkeypatch.setitem(stages.RUNNERS, "demo", slow_runner)
    assert stages.execute_job(str(tmp_path), stages.Job(ref, {}), force=False) == "computed"
    art = store.open(ref)
    assert 0.3 <= art.attrs["meta"]["seconds"] < 5 and stages.job_seconds(art) == art.attrs["meta"]["seconds"]
    # an artifact of an older eelrom timed only its write; the stage's own timer counts instead
    old = ArtifactRef("demo", "old")
    with store.writer(old, config={}) as w:
        w.attrs["meta"] = {"loop_seconds": 123.0}
    assert stages.job_seconds(store.open(old)) == 123.0


def test_distributed_needs_a_reachable_scheduler():
    from eelrom.errors import EelromError

    with pytest.raises(EelromError, match="needs --scheduler"):
        Executor("distributed")


def test_a_sweep_runs_on_a_dask_scheduler_given_by_address(tmp_path, tiny_mesh_store):
    from distributed import LocalCluster

    plan = _plan("simulate.steps=3", "simulate.run_trials=[40,17]")
    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=":0") as cluster:
        # a new store: created before the workers are asked whether they see it
        new = ArtifactStore(tmp_path / "new" / "store")
        with Executor(scheduler=cluster.scheduler_address, quiet=True) as ex:
            assert ex.kind == "distributed"
            summary = stages.run_stage("mesh", plan, new, ex, quiet=True)[-1]
            assert len(summary.computed) == 1
            store = _copy_store(tiny_mesh_store, tmp_path / "s")
            summary = stages.run_stage("simulate", plan, store, ex, quiet=True)[-1]
        assert len(summary.computed) == 2
        with Executor(scheduler=cluster.scheduler_address, quiet=True) as ex:
            from eelrom.errors import EelromError

            with pytest.raises(EelromError, match="not visible on 2 worker"):
                ex.check_shared_path(tmp_path / "nowhere")


def test_status_shows_how_far_running_jobs_are(tmp_path, tiny_mesh_store):
    store = _copy_store(tiny_mesh_store, tmp_path / "s")
    ref = stages.stage_jobs(_plan(), "simulate")["simulate"][0].ref
    with store.writer(ref, config={}) as w:  # a job of this (live) process, 2 of 5 steps done
        w.progress(2, 5)
        assert store.progress(ref) == pytest.approx(0.4)
        r = run_cli("status", TINY, "--store", str(store.root))
        assert r.returncode == 0, r.stderr
        line = next(x for x in r.stdout.splitlines() if x.strip().startswith("simulate"))
        assert line.split()[1:5] == ["0", "1", "(40%)", "1"]
        w.write("x", np.zeros(1), ("i",))
    assert store.exists(ref) and store.progress(ref) is None
    assert not (store.path(ref) / "progress.json").exists()


def test_progress_off_a_terminal_is_one_line_per_item(capsys):
    """In a log file a live bar would print only at the stage's end: each item prints a line instead."""
    with Executor(quiet=False) as ex:
        assert ex.map(lambda v: v * v, [(2,), (3,), (4,)], description="squares") == [4, 9, 16]
    lines = [x for x in capsys.readouterr().out.splitlines() if "squares" in x]
    assert [x.split(" ", 2)[2].split(",")[0] for x in lines] == ["1/3 done", "2/3 done", "3/3 done"]
    assert "left" in lines[0] and "left" not in lines[-1]
    from eelrom.parallel import format_duration
    assert [format_duration(s) for s in (42, 720, 12240)] == ["42 s", "12 min", "3.4 h"]


def _die():
    os._exit(1)


def test_a_killed_worker_is_one_sentence():
    import dask
    from distributed import LocalCluster

    from eelrom.errors import EelromError

    with dask.config.set({"distributed.scheduler.allowed-failures": 0}):
        with LocalCluster(n_workers=1, threads_per_worker=1, processes=True, dashboard_address=":0",
                          silence_logs=50) as cluster:
            with Executor(scheduler=cluster.scheduler_address, quiet=True) as ex:
                with pytest.raises(EelromError, match="a worker died while running a job"):
                    ex.map(_die, [(), ()], "trials")


@pytest.mark.parametrize("command", ["verify", "status"])
def test_a_store_that_is_a_file_is_one_sentence_and_rc_1(tmp_path, command):
    path = tmp_path / "store.txt"
    path.write_text("not a store")
    r = run_cli(command, "--store", str(path))
    assert r.returncode == 1 and len((r.stdout + r.stderr).strip().splitlines()) == 1, r.stdout + r.stderr
    assert "is a file, not a directory" in r.stderr


@pytest.mark.parametrize("command", ["verify", "status"])
def test_a_missing_store_is_one_sentence_and_rc_1(tmp_path, command):
    r = run_cli(command, TINY, "--store", str(tmp_path / "nowhere"))
    assert r.returncode == 1 and "does not exist" in r.stderr, r.stdout + r.stderr
    assert len((r.stdout + r.stderr).strip().splitlines()) == 1, r.stdout + r.stderr
    assert not (tmp_path / "nowhere").exists()  # reading a store makes none
