"""Fault injection: damaged artifacts, a full disk, a read-only store, a store that is a file, SIGINT
and SIGKILL mid-stage. For each: the exit code, one line naming what happened, nothing partial that
a later stage would trust, and, with the fault gone, a rerun that completes with the same artifact
keys and (sequential executor) bitwise the same arrays as a run that never saw the fault."""

import errno
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from conftest import ROOT
from eelrom import stages
from eelrom.cli import app
from eelrom.config import load_plan
from eelrom.parallel import Executor
from eelrom.store import ArtifactStore

TINY = str(ROOT / "pipelines" / "tiny.yaml")
LONG = "simulate.steps=1500"
#: SuperLU: bitwise repeatable (a multithreaded factorization may differ in the last bits)
SETS = ["simulate.integrator.factorization=superlu"]
CLI_SETS = [a for s in SETS for a in ("--set", s)]
#: arrays that record wall time, which no rerun repeats
TIMINGS = {"solve_seconds", "step_seconds"}


@pytest.fixture(scope="module")
def reference_store(tmp_path_factory):
    """The tiny plan run to the end with no fault, sequentially."""
    root = tmp_path_factory.mktemp("reference")
    with Executor(quiet=True) as ex:
        stages.run_plan(load_plan(TINY, SETS), ArtifactStore(root), ex, quiet=True)
    return root


def upstream_only(reference: Path, dst: Path) -> ArtifactStore:
    """A copy of the reference store with only the mesh, calibration and trials: what follows reads them."""
    for stage in ("mesh", "calibration", "simulate"):
        if (reference / stage).is_dir():
            shutil.copytree(reference / stage, dst / stage)
    return ArtifactStore(dst)


def cli(*args):
    return CliRunner().invoke(app, list(args))


def one_line(result) -> str:
    """The error line of a failed command (the runner joins stdout and stderr)."""
    lines = [ln for ln in result.output.strip().splitlines() if ln.strip()]
    assert len(lines) == 1, result.output
    assert "Traceback" not in result.output
    return " ".join(lines[0].split())


def assert_same_as_reference(store: ArtifactStore, reference: Path) -> None:
    plan = load_plan(TINY, SETS)
    ref_store = ArtifactStore(reference)
    for jobs in stages.plan_jobs(plan).values():
        for job in jobs:
            a, b = store.open(job.ref), ref_store.open(job.ref)
            names = sorted(a.group.array_keys())
            assert names == sorted(b.group.array_keys()), job.ref
            for name in set(names) - TIMINGS:
                x, y = a.load(name), b.load(name)
                nan = x.dtype.kind in "fc"
                assert np.array_equal(x, y, equal_nan=nan), (job.ref, name)
    assert sorted(store.complete_refs(), key=str) == sorted(ref_store.complete_refs(), key=str)


def trial_ref(trial: int):
    return stages.trial_job(load_plan(TINY, SETS), trial).ref


def remove_a_chunk(store):
    chunk = sorted((store.path(trial_ref(40)) / "states" / "c").rglob("*"))[-1]
    chunk.unlink()
    return trial_ref(40), "is missing"


def flip_a_byte(store):
    chunk = next(p for p in sorted((store.path(trial_ref(17)) / "outputs" / "c").rglob("*")) if p.is_file())
    data = bytearray(chunk.read_bytes())
    data[len(data) // 2] ^= 0x01
    chunk.write_bytes(bytes(data))
    return trial_ref(17), "does not match its checksum"


def remove_the_manifest(store):
    (store.path(trial_ref(40)) / "manifest.json").unlink()
    return trial_ref(40), "manifest.json is missing"


@pytest.mark.parametrize("damage", [remove_a_chunk, flip_a_byte, remove_the_manifest])
def test_a_damaged_artifact_stops_the_run_naming_it_and_verify_remove_lets_a_rerun_remake_it(
        tmp_path, reference_store, damage):
    root = tmp_path / "s"
    store = upstream_only(reference_store, root)
    ref, what = damage(store)
    r = cli("run", TINY, *CLI_SETS, "--store", str(root), "--out", str(tmp_path / "report"), "--quiet")
    assert r.exit_code == 1
    line = one_line(r)
    assert f"simulate artifact {ref.key}" in line and what in line and "eelrom verify --remove" in line
    assert not any(p.name.startswith(".tmp-") for d in root.iterdir() for p in d.iterdir())
    v = cli("verify", "--store", str(root))
    assert v.exit_code == 1 and f"damaged simulate/{ref.key}" in v.output and what in v.output
    v = cli("verify", "--store", str(root), "--remove")
    assert v.exit_code == 1 and f"removed simulate/{ref.key}" in v.output
    assert not store.exists(ref)
    if damage is not remove_a_chunk:  # the rerun after a removal is the same whatever the damage was
        return
    r = cli("run", TINY, *CLI_SETS, "--store", str(root), "--out", str(tmp_path / "report"), "--quiet")
    assert r.exit_code == 0, r.output
    assert cli("verify", TINY, *CLI_SETS, "--store", str(root)).exit_code == 0
    assert_same_as_reference(store, reference_store)


@pytest.mark.parametrize("code, phrase", [(errno.ENOSPC, "no space is left on the device"),
                                          (errno.EACCES, "permission is denied"),
                                          (errno.EROFS, "the file system is read-only")])
def test_an_os_error_is_one_phrase_naming_the_file(code, phrase):
    from eelrom.errors import describe_os_error

    assert describe_os_error(OSError(code, os.strerror(code), "/s/a.zarr")) == f"{phrase} (/s/a.zarr)"


def test_an_os_error_while_writing_names_the_artifact_and_keeps_the_complete_ones(
        tmp_path, reference_store, monkeypatch):
    """The OS refuses the third array write of the run (a patched write: a small tmpfs needs a mount);
    the other errors take the same path with their own phrase (the test above)."""
    from eelrom.store import ArtifactWriter

    code, phrase = errno.ENOSPC, "no space is left on the device"

    root = tmp_path / "s"
    store = upstream_only(reference_store, root)
    before = sorted(map(str, store.complete_refs()))
    real_write, calls = ArtifactWriter.write, []

    def failing_write(self, name, *args, **kwargs):
        calls.append(name)
        if len(calls) == 3:
            raise OSError(code, os.strerror(code), str(self.path / name))
        return real_write(self, name, *args, **kwargs)

    monkeypatch.setattr(ArtifactWriter, "write", failing_write)
    r = cli("run", TINY, *CLI_SETS, "--store", str(root), "--out", str(tmp_path / "report"), "--quiet")
    assert r.exit_code == 1
    line = one_line(r)
    assert phrase in line and "the complete artifacts" in line and "are kept" in line
    assert line.startswith("error: writing ") and " artifact " in line
    # the complete artifacts are whole, the failed one left no temporary
    assert set(before) <= set(map(str, store.complete_refs()))
    assert store.damaged() == []
    assert not any(p.name.startswith(".tmp-") for d in root.iterdir() for p in d.iterdir())
    monkeypatch.undo()
    r = cli("run", TINY, *CLI_SETS, "--store", str(root), "--out", str(tmp_path / "report"), "--quiet")
    assert r.exit_code == 0, r.output
    assert_same_as_reference(store, reference_store)


def test_a_store_that_is_a_file_is_one_sentence(tmp_path):
    f = tmp_path / "not-a-dir"
    f.write_text("x")
    r = cli("run", TINY, "--store", str(f), "--quiet")
    assert r.exit_code == 1
    assert "is a file, not a directory" in one_line(r)
    assert f.read_text() == "x"


def _signal_mid_trial(tmp_path, mesh_store, sig):
    """Start `eelrom simulate` on a 1500-step trial, signal it once it records progress."""
    root = tmp_path / "s"
    shutil.copytree(mesh_store, root)
    plan = load_plan(TINY, [LONG, "simulate.run_trials=[40]"])
    store = ArtifactStore(root)
    ref = stages.stage_jobs(plan, "simulate")["simulate"][0].ref
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    proc = subprocess.Popen([sys.executable, "-m", "eelrom.cli", "simulate", "--config", TINY, "--set",
                             LONG, "--set", "simulate.run_trials=[40]", "--store", str(root),
                             "--quiet"], env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            # a shell's background job ignores SIGINT, and Python keeps that: restore it
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    while proc.poll() is None and not store.progress(ref):  # until the trial records progress
        time.sleep(0.1)
    assert proc.poll() is None, proc.communicate()
    t0 = time.monotonic()
    proc.send_signal(sig)
    out, err = proc.communicate(timeout=60)
    return proc.returncode, out + err, time.monotonic() - t0, store, ref


def test_sigint_mid_stage_stops_with_one_line_and_leaves_nothing_partial(tmp_path, tiny_mesh_store):
    code, output, seconds, store, ref = _signal_mid_trial(tmp_path, tiny_mesh_store, signal.SIGINT)
    assert code == 130, output
    lines = [ln for ln in output.strip().splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("interrupted:"), output
    assert not store.exists(ref) and not store.partial(ref), "the writer removes its temporary as it unwinds"
    assert seconds < 30  # generous: one FEM step of the tiny mesh is milliseconds
    rerun_completes(store, ref)


def rerun_completes(store, ref):
    r = cli("simulate", "--config", TINY, "--set", LONG, "--set", "simulate.run_trials=[40]", "--store",
            str(store.root), "--quiet")
    assert r.exit_code == 0, r.output
    assert store.exists(ref) and not store.partial(ref) and store.damaged() == []
    assert np.isfinite(store.open(ref).load("states")).all()


def test_sigkill_mid_stage_leaves_only_a_temporary_that_no_stage_reads(tmp_path, tiny_mesh_store):
    code, _, _, store, ref = _signal_mid_trial(tmp_path, tiny_mesh_store, signal.SIGKILL)
    assert code == -signal.SIGKILL
    assert not store.exists(ref) and store.partial(ref)
    status = {(s, k): st for s, k, st, _ in stages.plan_status(load_plan(TINY, [LONG,
                                                                           "simulate.run_trials=[40]"]), store)}
    assert status[("simulate", ref.key)] == "partial"
    rerun_completes(store, ref)


def test_a_store_that_cannot_rename_names_the_artifact_and_leaves_no_temporary(tmp_path, reference_store,
                                                                               monkeypatch):
    """A file system without rename across its directories (EXDEV, as some network and object-store
    mounts report): the completion step fails, and nothing partial or complete-looking is left."""
    root = tmp_path / "s"
    store = upstream_only(reference_store, root)
    before = sorted(map(str, store.complete_refs()))
    real_rename = Path.rename

    def no_rename(self, target):
        if self.name.startswith(".tmp-"):
            raise OSError(errno.EXDEV, os.strerror(errno.EXDEV), str(self), str(target))
        return real_rename(self, target)

    monkeypatch.setattr(Path, "rename", no_rename)
    r = cli("run", TINY, *CLI_SETS, "--store", str(root), "--out", str(tmp_path / "report"), "--quiet")
    assert r.exit_code == 1
    line = one_line(r)
    assert "the store cannot rename across file systems" in line and "are kept" in line
    monkeypatch.undo()
    assert sorted(map(str, store.complete_refs())) == before
    assert not any(p.name.startswith(".tmp-") for d in root.iterdir() for p in d.iterdir())


def test_ctrl_c_inside_a_compiled_kernels_callback_is_still_ctrl_c(tmp_path, monkeypatch):
    """numba turns a KeyboardInterrupt raised while it calls back into Python into a SystemError
    caused by it; a job reports that as Ctrl-C, and any other SystemError as itself."""
    from eelrom.stages import execute
    from eelrom.stages.jobs import Job
    from eelrom.store import ArtifactRef

    def interrupted_kernel(*_):
        try:
            raise KeyboardInterrupt
        except KeyboardInterrupt as exc:
            raise SystemError("returned a result with an exception set") from exc

    def broken_kernel(*_):
        raise SystemError("a real interpreter fault")

    job = Job(ArtifactRef("simulate", "0" * 16), {}, {})
    monkeypatch.setitem(execute.RUNNERS, "simulate", interrupted_kernel)
    with pytest.raises(KeyboardInterrupt):
        execute.execute_job(str(tmp_path), job, False)
    monkeypatch.setitem(execute.RUNNERS, "simulate", broken_kernel)
    with pytest.raises(SystemError, match="real interpreter fault"):
        execute.execute_job(str(tmp_path), job, False)
