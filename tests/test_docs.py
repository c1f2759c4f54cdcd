"""The docs match the code: every Python block of README.md and docs/*.md runs, the links resolve,
and nothing in the repository refers to a file outside it."""

import re
import subprocess
import sys
import types

import numpy as np
import pytest

from conftest import ROOT, TRAIN_SETS


def python_blocks(page) -> list[str]:
    return re.findall(r"```python\n(.*?)```", page.read_text(), re.S)


def test_only_the_pages_whose_blocks_are_run_here_have_python_blocks():
    pages = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]
    assert {p.name for p in pages if python_blocks(p)} == {"README.md", "remote.md", "cluster.md"}


def test_the_readme_library_example_runs_and_plans_within_the_bound():
    text = (ROOT / "README.md").read_text()
    (code,) = re.findall(r"```python\n(.*?)```", text, re.S)
    scope: dict = {}
    exec(compile(code, "README.md", "exec"), scope)
    plan = scope["plan"]
    assert plan.shape == (2, 50) and np.abs(plan).max() <= 1.0 + 1e-12
    assert np.allclose(scope["rom"].simulate(scope["u"]), scope["y"], atol=1e-8)  # ERA recovers the plant
    assert scope["u_0"].shape == (2,) and np.abs(scope["u_0"]).max() <= 1.0 + 1e-12
    log = scope["log"]
    assert log.outputs.shape == (4, 41) and np.isfinite(log.outputs).all() and log.inputs.shape == (2, 40)
    assert not np.array_equal(log.measurements, log.outputs)  # the rig's noise and nothing else


def test_links_in_the_readme_and_docs_resolve():
    for page in [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]:
        for target in re.findall(r"\]\(([^)#]+)\)", page.read_text()):
            if "://" not in target:
                assert (page.parent / target).exists(), f"{page.name} links to missing {target}"


def test_nothing_refers_to_a_file_outside_the_repository():
    outside = ("DESIGN" + ".md", "../" + "shared")  # spelt apart so that this file does not match itself
    files = subprocess.run(["git", "ls-files"], cwd=ROOT, capture_output=True, text=True, check=True).stdout.split()
    for name in files:
        path = ROOT / name
        if path.suffix in {".py", ".md", ".yaml", ".toml", ".cfg", ""} and path.is_file():
            text = path.read_text(errors="ignore")
            assert not any(word in text for word in outside), name


def test_the_robot_file_page_shows_the_finger_example_as_it_is():
    import yaml

    text = (ROOT / "docs" / "robot-file.md").read_text()
    blocks = [b.split("```", 1)[0] for b in text.split("```yaml\n")[1:]]
    shown = next(yaml.safe_load(b) for b in blocks if b.startswith("name: finger"))
    assert shown == yaml.safe_load((ROOT / "examples" / "finger" / "robot.yaml").read_text())


def test_the_api_reference_builds_without_warnings(tmp_path):
    """docs/api: every module's docstrings through Sphinx autodoc and numpydoc, warnings as errors."""
    import shutil
    import sys

    src = tmp_path / "api"
    shutil.copytree(ROOT / "docs" / "api", src, ignore=shutil.ignore_patterns("generated", "_build"))
    r = subprocess.run([sys.executable, "-m", "sphinx", "-q", "-W", "-b", "html", str(src), str(tmp_path / "html")],
                       capture_output=True, text=True, timeout=900)
    assert r.returncode == 0, r.stderr[-3000:]
    pages = {p.name for p in (tmp_path / "html" / "generated").glob("*.html")}
    assert {"eelrom.control.mpc.html", "eelrom.rom.lopinf.html", "eelrom.mesh.robot_file.html"} <= pages


LIBRARY = ("eelrom.rom", "eelrom.estimation", "eelrom.control", "eelrom.fem.params")


def _library_callables():
    """(name, object) of every public function and method the library packages export."""
    import importlib
    import inspect

    for pkg in LIBRARY:
        mod = importlib.import_module(pkg)
        for name in getattr(mod, "__all__", [n for n in vars(mod) if not n.startswith("_")]):
            obj = getattr(mod, name)
            if inspect.isfunction(obj):
                yield f"{pkg}.{name}", obj
            elif inspect.isclass(obj) and obj.__module__.startswith("eelrom"):
                yield f"{pkg}.{name}", obj
                for attr, member in vars(obj).items():
                    if not attr.startswith("_") and (inspect.isfunction(member) or isinstance(member, property)):
                        yield f"{pkg}.{name}.{attr}", member


def test_every_library_function_has_returns_and_an_example_that_runs():
    """The library API (the packages' ``__all__``): each function and method documents what it returns
    and shows one example; the examples run as doctests."""
    import doctest
    import inspect

    flags = doctest.ELLIPSIS | doctest.NORMALIZE_WHITESPACE
    missing, finder, runner = [], doctest.DocTestFinder(recurse=False), doctest.DocTestRunner(optionflags=flags)
    for qual, obj in _library_callables():
        doc = inspect.getdoc(obj.fget if isinstance(obj, property) else obj) or ""
        fn = obj.fget if isinstance(obj, property) else obj
        returns_something = inspect.signature(fn).return_annotation not in (None, "None")
        if not isinstance(obj, property) and inspect.isfunction(fn) and returns_something and "Returns\n-------" not in doc:
            missing.append(f"{qual}: no Returns section")
        if not isinstance(obj, property) and ">>>" not in doc:
            missing.append(f"{qual}: no example")
        for test in finder.find(fn, qual, globs={**vars(inspect.getmodule(fn)), "np": np}):
            runner.run(test)
    assert not missing, "\n".join(missing)
    assert runner.failures == 0 and runner.tries > 0



REMOTE = ROOT / "docs" / "remote.md"
REMOTE_BLOCKS = ("stages.deployed_controller", "def ask(", "zmq.auth", "Sofa.Core", "rclpy")


def remote_block(marker: str, endpoint: str) -> str:
    """The one Python block of docs/remote.md that holds ``marker``, aimed at ``endpoint``."""
    (code,) = [b for b in python_blocks(REMOTE) if marker in b]
    return code.replace("tcp://127.0.0.1:5555", endpoint)


def test_each_python_block_of_the_remote_page_is_run_by_one_test():
    blocks = python_blocks(REMOTE)
    assert sorted(next(m for m in REMOTE_BLOCKS if m in b) for b in blocks) == sorted(REMOTE_BLOCKS)


@pytest.fixture
def served():
    """The toy controller (p = 1, m = 2, 50 reference steps) served over loopback."""
    from test_remote import Running, free_endpoint, toy_controller

    from eelrom.remote.server import ControllerServer

    endpoint, server = free_endpoint(), ControllerServer(toy_controller())
    running = Running(server, endpoint)
    yield endpoint, server
    running.stop()


def _module(name: str, **attrs) -> types.ModuleType:
    module = types.ModuleType(name)
    module.__dict__.update(attrs)
    return module


def test_the_in_process_controller_block_runs_on_a_store(trained):
    plan, store = trained
    code = remote_block("stages.deployed_controller", "")
    code = code.replace('load_plan("quick")', f"load_plan({str(ROOT / 'pipelines' / 'tiny.yaml')!r}, {TRAIN_SETS!r})")
    code = code.replace('"eelrom-store"', repr(str(store.root))).replace("r=18", "r=2")
    scope = {"y": np.zeros(40)}  # the neutral output's shape: the tiny eel's 20 points, x and z
    exec(compile(code, str(REMOTE), "exec"), scope)
    assert scope["u"].shape == (6,) and np.abs(scope["u"]).max() <= scope["controller"].mpc.u_max + 1e-9


def test_the_plain_pyzmq_client_block_closes_the_loop(served):
    endpoint, server = served
    applied = []
    scope = {"read_markers": lambda: [0.0], "set_pressures": applied.append}
    exec(compile(remote_block("def ask(", endpoint), str(REMOTE), "exec"), scope)
    # the block leaves its socket open, as a script that exits may; a test process must close it, or
    # collecting its context later waits forever on the socket's default (infinite) linger
    scope["sock"].close(linger=0)
    assert len(applied) == 50 and applied[0] == pytest.approx([0.25, -0.25])
    assert server.stats.measurements == 50 and server.stats.errors == 0


def test_the_curve_block_connects_a_plain_pyzmq_plant_to_a_keyed_server(tmp_path, monkeypatch):
    from test_remote import Running, free_endpoint, toy_controller

    from eelrom.remote.protocol import decode, encode
    from eelrom.remote.security import make_keys, server_keys
    from eelrom.remote.server import ControllerServer, bind

    make_keys(tmp_path / "keys")
    monkeypatch.chdir(tmp_path)
    endpoint = free_endpoint()
    running = Running(ControllerServer(toy_controller()), bind(endpoint, server_keys(tmp_path / "keys")))
    scope: dict = {}
    try:
        exec(compile(remote_block("zmq.auth", endpoint), str(REMOTE), "exec"), scope)
        sock = scope["sock"]
        sock.send(encode({"type": "hello"}))
        assert sock.poll(2000) and decode(sock.recv())["type"] == "hello"
        sock.close(linger=0)
    finally:
        running.stop()


def test_the_sofa_sketch_runs_with_a_stand_in_for_sofa(monkeypatch):
    from test_remote import Running, free_endpoint

    from eelrom.control import MPC, Controller
    from eelrom.remote.server import ControllerServer
    from eelrom.rom import LinearROM

    # the toy plant seen at one marker's x and z (p = 2): the same inputs as the toy's
    rom = LinearROM([[0.5]], [[1.0, -1.0]], [[1.0], [1.0]], np.zeros((2, 2)), 0.01)
    mpc = MPC(rom, horizon=5, output_weights=1.0, input_weight=0.0, rate_weight=0.0, u_max=1.0)
    endpoint, server = free_endpoint(), ControllerServer(Controller(mpc, np.array([[0.05, 0.05]]), np.full((2, 50), 0.5)))
    running = Running(server, endpoint)
    core = _module("Sofa.Core", Controller=type("Controller", (), {"__init__": lambda self, **kw: None}))
    monkeypatch.setitem(sys.modules, "Sofa", _module("Sofa", Core=core))
    monkeypatch.setitem(sys.modules, "Sofa.Core", core)
    scope: dict = {}
    exec(compile(remote_block("Sofa.Core", endpoint), str(REMOTE), "exec"), scope)
    markers = types.SimpleNamespace(position=types.SimpleNamespace(value=np.zeros((1, 3))))  # x and z: p = 2
    chambers = [types.SimpleNamespace(value=[0.0]) for _ in range(2)]
    try:
        controller = scope["EelromController"](markers, chambers, 0.01)
        for _ in range(3):
            controller.onAnimateBeginEvent(None)
    finally:
        running.stop()
    assert server.stats.measurements == 3 and controller.k == 3
    assert chambers[0].value[0] == pytest.approx(-chambers[1].value[0]) and 0 < chambers[0].value[0] <= 1.0


def test_the_ros2_sketch_runs_with_a_stand_in_for_rclpy(served, monkeypatch):
    endpoint, server = served
    published = []

    class Node:
        def __init__(self, name):
            self.timers = []

        def create_subscription(self, kind, topic, callback, depth):
            self.on_markers = callback

        def create_publisher(self, kind, topic, depth):
            return types.SimpleNamespace(publish=published.append)

        def create_timer(self, period, callback):
            self.timers.append((period, callback))

    def spin(node):  # one marker message, then three ticks of the timer
        node.on_markers(types.SimpleNamespace(data=[0.0]))
        for _ in range(3):
            node.timers[0][1]()

    msg = _module("std_msgs.msg", Float64MultiArray=lambda data=None: types.SimpleNamespace(data=data))
    for name, module in {"rclpy": _module("rclpy", init=lambda: None, spin=spin),
                         "rclpy.node": _module("rclpy.node", Node=Node),
                         "std_msgs": _module("std_msgs", msg=msg), "std_msgs.msg": msg}.items():
        monkeypatch.setitem(sys.modules, name, module)
    exec(compile(remote_block("rclpy", endpoint), str(REMOTE), "exec"), {})
    assert len(published) == 3 and published[0].data == pytest.approx([0.25, -0.25])
    assert server.stats.measurements == 3


def test_the_cluster_recipe_makes_one_core_one_thread_jobs_and_runs_the_plan_on_them(tmp_path, monkeypatch):
    """docs/cluster.md's block with the real dask-jobqueue: the job script it would submit, and the
    eelrom command it runs (checked by running `eelrom status` with the same plan)."""
    import dask_jobqueue

    from conftest import run_cli

    (code,) = python_blocks(ROOT / "docs" / "cluster.md")
    made, calls = [], []
    monkeypatch.setattr(dask_jobqueue.SLURMCluster, "scale", lambda self, n=None, jobs=0, **kw: made.append((self, jobs)))
    monkeypatch.setattr(subprocess, "run", lambda argv, check: calls.append(argv))
    try:
        exec(compile(code, "docs/cluster.md", "exec"), {})
    finally:
        for cluster, _ in made:
            cluster.close()
    ((cluster, jobs),), (argv,) = [m for m in made if m[1]], calls  # construction and close scale to 0
    script = cluster.job_script()
    assert jobs == 32 and "--cpus-per-task=1" in script and "--nthreads 1" in script and "--no-nanny" in script
    assert "export OMP_NUM_THREADS=1 MKL_NUM_THREADS=1 OPENBLAS_NUM_THREADS=1" in script
    assert argv[:3] == ["eelrom", "run", "pipelines/paper.yaml"]
    assert argv[argv.index("--scheduler") + 1] == cluster.scheduler_address
    monkeypatch.undo()  # subprocess.run again
    r = run_cli("status", str(ROOT / argv[2]), "--store", str(tmp_path), "--quiet")
    assert r.returncode == 0 and "missing" in r.stdout, r.stderr

