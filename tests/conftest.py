"""Shared fixtures: a tiny plan and a store in a temporary directory."""

import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(Path(__file__).parent))


@pytest.fixture
def store_dir(tmp_path):
    return tmp_path / "store"


@pytest.fixture(scope="session")
def tiny_plan():
    from eelrom.config import load_plan

    return load_plan(ROOT / "pipelines" / "tiny.yaml")


@pytest.fixture(scope="session")
def tiny_mesh_store(tmp_path_factory, tiny_plan):
    """A store holding the tiny mesh, built once per test run."""
    from eelrom import stages
    from eelrom.parallel import Executor
    from eelrom.store import ArtifactStore

    root = tmp_path_factory.mktemp("meshstore")
    with Executor(quiet=True) as ex:
        stages.run_stage("mesh", tiny_plan, ArtifactStore(root), ex, quiet=True)
    return root


def run_cli(*args, cwd=None, env=None, timeout=600):
    """Run the real CLI in a subprocess; returns CompletedProcess."""
    e = dict(os.environ)
    e["PYTHONPATH"] = str(ROOT) + os.pathsep + e.get("PYTHONPATH", "")
    e.update(env or {})
    return subprocess.run([sys.executable, "-m", "eelrom.cli", *args], capture_output=True, text=True,
                          cwd=cwd, env=e, timeout=timeout)


TRAIN_SETS = ["simulate.steps=40", "simulate.run_trials=[40,17,36]"]


@pytest.fixture(scope="session")
def trained(tmp_path_factory, tiny_mesh_store):
    """The tiny plan simulated (3 trials of 40 steps) and its training sweep, in a store shared by the test run."""
    import shutil

    from eelrom import stages
    from eelrom.config import load_plan
    from eelrom.parallel import Executor
    from eelrom.store import ArtifactStore

    root = tmp_path_factory.mktemp("train")
    shutil.copytree(tiny_mesh_store, root, dirs_exist_ok=True)
    plan = load_plan(ROOT / "pipelines" / "tiny.yaml", TRAIN_SETS)
    store = ArtifactStore(root)
    with Executor(quiet=True) as ex:
        stages.run_stage("simulate", plan, store, ex, quiet=True)
        stages.run_stage("train", plan, store, ex, quiet=True)
    return plan, store
