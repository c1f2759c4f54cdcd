"""The store on object storage: the tiny plan on a local S3 server (moto's server mode on loopback,
started and stopped here), a worker killed mid-artifact, `verify`, and a second run that skips
what is complete."""

import os
import re
import signal
import socket
import subprocess
import sys
import time

import numpy as np
import pytest

from conftest import ROOT, run_cli

TINY = str(ROOT / "pipelines" / "tiny.yaml")
#: the tiny plan with one ROM per method and one control experiment: every stage, half its artifacts
ONE_EACH = ["train.lopinf.r=[4]", "train.lopinf.trial_sets=[[40,17]]", "train.dmdc.r=[2]", "train.era.r=[2]",
            "train.era.trial_sets=[[40]]", "control.experiments=[]"]
SETS = sum((["--set", s] for s in ONE_EACH), [])


@pytest.fixture(scope="module")
def s3(tmp_path_factory):
    """The environment that points fsspec at a moto S3 server on 127.0.0.1 (only loopback traffic)."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    log = open(tmp_path_factory.mktemp("moto") / "server.log", "w")
    server = subprocess.Popen([sys.executable, "-m", "moto.server", "-H", "127.0.0.1", "-p", str(port)],
                              stdout=log, stderr=subprocess.STDOUT)
    env = {"AWS_ACCESS_KEY_ID": "testing", "AWS_SECRET_ACCESS_KEY": "testing", "AWS_DEFAULT_REGION": "us-east-1",
           "FSSPEC_S3_ENDPOINT_URL": f"http://127.0.0.1:{port}", "NO_PROXY": "127.0.0.1"}
    for _ in range(100):
        try:
            socket.create_connection(("127.0.0.1", port), timeout=0.2).close()
            break
        except OSError:
            time.sleep(0.1)
    saved = {k: os.environ.get(k) for k in env}
    os.environ.update(env)
    try:
        yield env
    finally:
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v
        server.terminate()
        server.wait(timeout=30)
        log.close()


@pytest.fixture(scope="module")
def tiny_on_s3(s3, tmp_path_factory):
    """The tiny plan (one ROM per method) run end to end into s3://eelrom/tiny."""
    r = run_cli("run", TINY, *SETS, "--store", "s3://eelrom/tiny", "--quiet",
                "--out", str(tmp_path_factory.mktemp("report")), env=s3)
    assert r.returncode == 0, r.stdout + r.stderr
    return "s3://eelrom/tiny"


def test_the_tiny_plan_runs_end_to_end_on_object_storage_and_a_rerun_skips_it(s3, tiny_on_s3, tmp_path):
    from eelrom import stages
    from eelrom.config import load_plan
    from eelrom.store import ArtifactStore
    from eelrom.store.objects import ObjectStore

    store, plan = ArtifactStore(tiny_on_s3), load_plan(TINY, ONE_EACH)
    assert isinstance(store, ObjectStore)
    status = stages.plan_status(plan, store)
    assert status and all(state == "complete" for _, _, state, _ in status), status
    run = next(j for j in stages.stage_jobs(plan, "control")["control"])
    art = store.open(run.ref)
    assert np.isfinite(art.attrs["e_r"]) and art.load("outputs").shape[1] == art.config["mpc"]["steps"] + 1
    again = run_cli("run", TINY, *SETS, "--store", tiny_on_s3, "--no-report", env=s3)
    assert again.returncode == 0, again.stderr
    computed = re.findall(r"(\d+) computed", again.stdout)
    assert computed and set(computed) == {"0"}, again.stdout
    checked = run_cli("verify", "--store", tiny_on_s3, env=s3)
    assert checked.returncode == 0 and f"{len(status)} of {len(status)} complete artifacts" in checked.stdout, \
        checked.stdout


def test_a_worker_killed_mid_artifact_publishes_nothing_and_a_rerun_completes(s3, tiny_on_s3):
    """The killed process is a whole `eelrom simulate`, as a worker is: nothing unwinds."""
    from eelrom import stages
    from eelrom.config import load_plan
    from eelrom.errors import MissingArtifactError
    from eelrom.store import ArtifactStore

    root, sets = tiny_on_s3, ["simulate.steps=600", "simulate.run_trials=[40]"]  # the tiny plan's mesh, a longer trial
    store = ArtifactStore(root)
    plan = load_plan(TINY, sets)
    mesh = stages.mesh_jobs(plan)[0].ref
    ref = stages.stage_jobs(plan, "simulate")["simulate"][0].ref
    env = dict(os.environ, PYTHONPATH=str(ROOT), **s3)
    proc = subprocess.Popen([sys.executable, "-m", "eelrom.cli", "simulate", TINY, *sum((["--set", s] for s in sets), []),
                             "--store", root, "--quiet"], env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True)
    while proc.poll() is None and not store.progress(ref):  # until the trial records how far it is
        time.sleep(0.2)
    assert proc.poll() is None, proc.communicate()
    proc.send_signal(signal.SIGKILL)
    proc.wait(timeout=60)
    assert not store.exists(ref) and store.partial(ref), "the killed writer's prefix is there, unpublished"
    with pytest.raises(MissingArtifactError, match="is incomplete"):  # what a later stage meets
        store.open(ref)
    assert run_cli("verify", "--store", root, env=s3).returncode == 0  # only complete artifacts are judged
    done = run_cli("simulate", TINY, *sum((["--set", s] for s in sets), []), "--store", root, "--quiet", env=s3)
    assert done.returncode == 0, done.stdout + done.stderr
    assert store.exists(ref) and store.exists(mesh)
    assert not store.partial(ref), "the dead writer's prefix is removed once the artifact is published"
    assert np.isfinite(store.open(ref).load("states")).all()


def test_a_damaged_object_is_named_by_verify_and_removed_for_a_rerun(s3, tiny_on_s3):
    from eelrom import stages
    from eelrom.config import load_plan
    from eelrom.errors import DamagedArtifactError
    from eelrom.store import ArtifactStore

    store = ArtifactStore(tiny_on_s3)
    ref = stages.mesh_jobs(load_plan(TINY))[0].ref
    prefix = store.path(ref).split("://", 1)[1]
    chunk = next(p for p in store.fs.find(prefix) if "/nodes/c/" in p)
    data = bytearray(store.fs.cat_file(chunk))
    data[-1] ^= 0xFF
    store.fs.pipe_file(chunk, bytes(data))
    with pytest.raises(DamagedArtifactError, match="does not match its checksum"):
        store.verify(ref, checksums=True)
    bad = run_cli("verify", "--store", tiny_on_s3, "--remove", env=s3)
    assert bad.returncode == 1 and f"removed {ref}" in bad.stdout, bad.stdout
    assert not store.exists(ref)
    assert run_cli("mesh", TINY, "--store", tiny_on_s3, "--quiet", env=s3).returncode == 0
    assert store.exists(ref) and store.damaged([ref]) == []


def test_a_store_without_credentials_is_one_sentence(tmp_path):
    env = {"AWS_ACCESS_KEY_ID": "", "AWS_SECRET_ACCESS_KEY": "", "FSSPEC_S3_ENDPOINT_URL": "http://127.0.0.1:9",
           "AWS_SHARED_CREDENTIALS_FILE": str(tmp_path / "none"), "AWS_CONFIG_FILE": str(tmp_path / "none"),
           "AWS_EC2_METADATA_DISABLED": "true"}
    r = run_cli("status", TINY, "--store", "s3://nowhere/x", env=env, timeout=120)
    assert r.returncode != 0 and "Traceback" not in r.stderr
    assert "the store s3://nowhere/x failed" in r.stdout + r.stderr, r.stdout + r.stderr
