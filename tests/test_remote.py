"""The controller in its own process: the protocol's checks, the faults it survives (each over
loopback, bounded by the client's timeouts), and the two-process loop against the in-process one."""

from __future__ import annotations

import os
import shutil
import socket
import subprocess
import sys
import threading
import time

import numpy as np
import pytest

from conftest import ROOT, TRAIN_SETS, run_cli

#: the tiny plan's LOpInf r = 2 does no better than zero input on its training trial, so its check
#: would hold it at zero pressure; the tests of the transport serve it unchecked
SERVED_SETS = [*TRAIN_SETS, "control.check_threshold=null"]
from eelrom.control import MPC, Controller
from eelrom.remote.client import Client, NoReply
from eelrom.remote.protocol import decode, encode
from eelrom.remote.server import ControllerServer, bind, serve
from eelrom.rom import LinearROM

zmq = pytest.importorskip("zmq")


def free_endpoint() -> str:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return f"tcp://127.0.0.1:{s.getsockname()[1]}"


def toy_controller() -> Controller:
    """x+ = 0.5 x + u_0 - u_1 (one antagonistic pair), y = x, tracking 0.5."""
    rom = LinearROM([[0.5]], [[1.0, -1.0]], [[1.0]], np.zeros((1, 2)), 0.01)
    mpc = MPC(rom, horizon=5, output_weights=1.0, input_weight=0.0, rate_weight=0.0, u_max=1.0)
    return Controller(mpc, np.array([[0.1]]), np.full((1, 50), 0.5))


class Running:
    """``serve`` in a thread until ``stop()``."""

    def __init__(self, server: ControllerServer, endpoint: str):
        self.done = False
        self.thread = threading.Thread(target=serve, args=(server, endpoint), kwargs={"stop": lambda: self.done},
                                       daemon=True)
        self.thread.start()

    def stop(self) -> None:
        self.done = True
        self.thread.join(5)
        assert not self.thread.is_alive()


def test_bad_requests_get_an_error_naming_the_field_and_the_server_keeps_answering():
    endpoint, server = free_endpoint(), ControllerServer(toy_controller())
    running = Running(server, endpoint)
    sock = zmq.Context.instance().socket(zmq.REQ)
    sock.setsockopt(zmq.LINGER, 0)
    sock.setsockopt(zmq.RCVTIMEO, 2000)
    sock.connect(endpoint)
    try:
        replies = []
        bad = (b"not json", b"[1, 2]", encode({"type": "launch"}), encode({"type": "measure", "y": [0.0, 1.0]}),
               b'{"type": "measure", "y": [NaN]}', encode({"type": "measure", "y": ["a"]}),
               encode({"type": "measure", "t": "soon", "y": [0.0]}),
               encode({"type": "measure", "seq": 1.5, "y": [0.0]}))
        for raw in bad:
            sock.send(raw)
            replies.append(decode(sock.recv()))
        assert [r["type"] for r in replies] == ["error"] * 8
        assert [r["field"] for r in replies] == ["message", "message", "type", "y", "y", "y", "t", "seq"]
        assert "non-finite" in replies[4]["message"] and "2 values" in replies[3]["message"]
        sock.send(encode({"type": "measure", "seq": 7, "t": 0.0, "y": [0.0]}))
        good = decode(sock.recv())
        assert good["type"] == "input" and good["seq"] == 7 and good["u"] == pytest.approx([0.25, -0.25])
        assert server.stats.errors == 8 and server.stats.measurements == 1
    finally:
        sock.close()
        running.stop()


def test_every_time_gets_an_input_or_a_sentence_naming_t_and_the_server_keeps_answering():
    # the reference has 50 samples (steps 0..49, 0..0.49 s at dt = 10 ms)
    endpoint, server = free_endpoint(), ControllerServer(toy_controller())
    running = Running(server, endpoint)
    c = Client(endpoint, timeout=2.0)
    try:
        for t in (1e17, 1e300, -1.0, -0.006, 0.5):
            reply = c.measure([0.0], t, 0)
            assert reply["type"] == "error" and reply["field"] == "t", (t, reply)
            assert reply["message"].startswith(f"t = {t!r} s is outside the reference") and "0..49" in reply["message"]
        for t, k in ((-0.004, 0), (0.49, 49), (0.2, 20)):
            reply = c.measure([0.0], t, 0)
            assert reply["type"] == "input" and reply["k"] == k, (t, reply)
        assert server.stats.errors == 5 and server.stats.measurements == 3
    finally:
        c.close()
        running.stop()


def test_a_second_plant_is_refused_while_the_first_is_controlled():
    endpoint, server = free_endpoint(), ControllerServer(toy_controller(), silence=5.0)
    running = Running(server, endpoint)
    first, second = Client(endpoint, timeout=2.0), Client(endpoint, timeout=2.0)
    try:
        assert first.hello()["type"] == "hello"
        assert first.measure([0.0], 0.0, 0)["type"] == "input"
        reply = second.hello()
        assert reply["type"] == "error" and "another plant is being controlled" in reply["message"]
        reply = first.measure([0.1], 0.01, 1)
        assert reply["type"] == "input" and reply["k"] == 1  # the first plant's loop goes on undisturbed
    finally:
        first.close()
        second.close()
        running.stop()


def test_a_busy_port_is_one_sentence_and_nothing_is_served(trained, tmp_path):
    plan, store = trained
    endpoint = free_endpoint()
    with zmq.Context.instance().socket(zmq.REP) as holder:
        holder.bind(endpoint)
        out = run_cli("serve", str(ROOT / "pipelines" / "tiny.yaml"), "--store", str(store.root),
                      *[a for s in SERVED_SETS for a in ("--set", s)], "--method", "lopinf", "--r", "2",
                      "--endpoint", endpoint, timeout=120)
    assert out.returncode != 0 and "serving" not in out.stdout
    lines = [line for line in (out.stdout + out.stderr).splitlines() if line.strip()]
    assert len(lines) == 1 and "cannot listen at" in lines[0] and "in use" in lines[0], lines


def test_a_client_without_the_token_is_refused():
    endpoint = free_endpoint()
    server = ControllerServer(toy_controller(), token="s3cret")
    running = Running(server, endpoint)
    try:
        for token in (None, "guess"):
            c = Client(endpoint, token=token, timeout=2.0)
            reply = c.measure([0.0], 0.0, 0)
            assert reply["type"] == "error" and reply["field"] == "token"
            c.close()
        c = Client(endpoint, token="s3cret", timeout=2.0)
        assert c.hello()["p"] == 1 and c.measure([0.0], 0.0, 0)["type"] == "input"
        c.close()
        assert server.stats.measurements == 1
    finally:
        running.stop()


def test_a_curve_encrypted_loop_answers_its_plant_and_no_one_else(tmp_path):
    from eelrom.remote.security import CurveKeys, client_keys, make_keys, server_keys

    assert run_cli("serve", "--keygen", str(tmp_path / "keys")).returncode == 0
    again = run_cli("serve", "--keygen", str(tmp_path / "keys"))
    assert again.returncode == 1 and "already holds" in again.stderr
    assert len(again.stderr.strip().splitlines()) == 1
    make_keys(tmp_path / "other")
    endpoint = free_endpoint()
    listener = bind(endpoint, server_keys(tmp_path / "keys"))
    server = ControllerServer(toy_controller())
    running = Running(server, listener)
    ours, theirs = client_keys(tmp_path / "keys"), client_keys(tmp_path / "other")
    try:
        c = Client(endpoint, keys=ours, timeout=2.0)
        assert c.hello()["type"] == "hello"
        assert c.measure([0.0], 0.0, 0)["u"] == pytest.approx([0.25, -0.25])
        c.close()
        strangers = {"no keys": None, "an unknown plant key": CurveKeys(theirs.public, theirs.secret,
                                                                        server_public=ours.server_public),
                     "another server's key": CurveKeys(ours.public, ours.secret, server_public=theirs.server_public)}
        for who, keys in strangers.items():
            c = Client(endpoint, keys=keys, timeout=0.5)
            with pytest.raises(NoReply):
                c.measure([0.0], 0.01, 1)
            c.close()
        assert server.stats.measurements == 1 and server.stats.errors == 0  # nothing reached the controller
        c = Client(endpoint, keys=ours, timeout=2.0)
        assert c.measure([0.0], 0.01, 1)["type"] == "input"  # still serving its plant
        c.close()
    finally:
        running.stop()


def test_an_endpoint_beyond_this_machine_needs_keys_or_insecure(tmp_path):
    from eelrom.errors import InvalidArgument

    with pytest.raises(InvalidArgument, match="can be reached from other machines"):
        bind("tcp://0.0.0.0:5555")
    r = run_cli("serve", "tiny", "--endpoint", "tcp://0.0.0.0:5555", "--store", str(tmp_path))
    assert r.returncode == 1 and "--keys DIR" in r.stderr and "--insecure" in r.stderr
    assert len((r.stdout + r.stderr).strip().splitlines()) == 1


def test_a_silent_plant_gets_the_safe_input_when_it_returns():
    endpoint = free_endpoint()
    lines: list[str] = []
    server = ControllerServer(toy_controller(), silence=0.2, log=lines.append)
    running = Running(server, endpoint)
    try:
        c = Client(endpoint, timeout=2.0)
        c.hello()
        first = c.measure([0.0], 0.0, 0)
        assert not first["safe"] and max(first["u"]) > 0
        time.sleep(0.5)  # silent for longer than 0.2 s: the server reports it while waiting
        assert any("silent" in s for s in lines)
        back = c.measure([0.3], 0.3, 1)
        assert back["safe"] and back["u"] == [0.0, 0.0]
        after = c.measure([0.3], 0.31, 2)
        assert not after["safe"] and after["k"] == 31  # restarted at the returning measurement's time
        c.close()
    finally:
        running.stop()


def test_the_client_reconnects_to_a_restarted_server_and_a_restarted_plant_starts_afresh():
    endpoint = free_endpoint()
    running = Running(ControllerServer(toy_controller()), endpoint)
    c = Client(endpoint, timeout=0.3)
    assert c.measure([0.0], 0.0, 0)["type"] == "input"
    running.stop()
    t0 = time.monotonic()
    with pytest.raises(NoReply):
        c.measure([0.0], 0.01, 1)
    assert time.monotonic() - t0 < 2.0
    server = ControllerServer(toy_controller())
    running = Running(server, endpoint)
    try:
        reply = None
        for _ in range(20):  # the renewed socket finds the new server
            try:
                reply = c.measure([0.0], 0.01, 1)
                break
            except NoReply:
                pass
        assert reply is not None and reply["type"] == "input"
        c.close()
        time.sleep(server.silence + 0.1)  # one plant per controller: a hello is taken once the last plant is silent
        fresh = Client(endpoint, timeout=2.0)  # a restarted plant says hello: the controller starts over
        assert fresh.hello()["type"] == "hello" and server.controller.k == 0
        assert fresh.measure([0.0], 0.0, 0)["k"] == 0
        fresh.close()
    finally:
        running.stop()


def test_two_processes_over_loopback_reproduce_the_in_process_loop(trained, tmp_path):
    """`eelrom serve` and `eelrom plant` (back to back, no real-time pacing, CURVE-encrypted) apply the
    inputs the control stage's in-process loop applied, to within the FEM's linear-solver tolerance."""
    from eelrom import stages
    from eelrom.parallel import Executor
    from eelrom.store import ArtifactStore

    from eelrom.config import load_plan

    _, store = trained
    plan = load_plan(ROOT / "pipelines" / "tiny.yaml", SERVED_SETS)
    root = tmp_path / "store"
    shutil.copytree(store.root, root)
    st = ArtifactStore(root)
    with Executor(quiet=True) as ex:
        stages.run_stage("control", plan, st, ex, quiet=True)
    job = stages.select_control_run(plan, method="lopinf", r=2)
    in_process = st.open(job.ref).load("inputs")
    endpoint = free_endpoint()
    sets = [a for s in SERVED_SETS for a in ("--set", s)]
    assert run_cli("serve", "--keygen", str(tmp_path / "keys")).returncode == 0  # the loop runs encrypted
    args = [str(ROOT / "pipelines" / "tiny.yaml"), *sets, "--store", str(root), "--run", job.ref.key,
            "--endpoint", endpoint, "--keys", str(tmp_path / "keys")]
    server = subprocess.Popen([sys.executable, "-m", "eelrom.cli", "serve", *args, "-q"],
                              env={**os.environ, "PYTHONPATH": str(ROOT)}, stdout=subprocess.PIPE,
                              stderr=subprocess.PIPE, text=True)
    try:
        r = run_cli("plant", *args, "--no-pace", "--log", str(tmp_path / "plant.npz"), timeout=300)
        assert r.returncode == 0, r.stdout + r.stderr
    finally:
        server.terminate()
        _, err = server.communicate(timeout=30)
    log = np.load(tmp_path / "plant.npz")
    assert log["inputs"].shape == in_process.shape
    u_max = float(np.abs(in_process).max())
    assert u_max > 0 and np.abs(log["inputs"] - in_process).max() <= 1e-6 * u_max, err
    assert not log["missed"].any() and not log["safe"].any()
    # what the client can get beside the inputs: the run named as status -a names it, its ROM, its reference
    status = run_cli("status", str(ROOT / "pipelines" / "tiny.yaml"), *sets, "--store", str(root), "-a",
                     env={"COLUMNS": "200"})
    assert status.returncode == 0 and job.ref.key in status.stdout
    row = " ".join(line for line in status.stdout.splitlines() if job.ref.key in line)
    assert "lopinf r=2 on 40,17, trial 17" in " ".join(row.split()), status.stdout
    pick = [str(ROOT / "pipelines" / "tiny.yaml"), *sets, "--store", str(root), "--method", "lopinf", "--r", "2",
            "--trial", "17"]
    assert run_cli("export", str(tmp_path / "rom.npz"), *pick, "--rom").returncode == 0
    controller = stages.deployed_controller(st, job)
    rom = LinearROM.load(tmp_path / "rom.npz")
    for name, a in controller.rom.arrays().items():
        assert np.array_equal(getattr(rom, name), a), name
    assert rom.dt == controller.dt
    assert np.array_equal(np.load(tmp_path / "rom.npz")["neutral_output"], controller.neutral_output)
    assert run_cli("export", str(tmp_path / "run.h5"), *pick).returncode == 0
    import h5py

    art, rest = st.open(job.ref), st.open(job.upstream["dataset"]).load("neutral_output")[:, None]
    with h5py.File(tmp_path / "run.h5") as f:
        assert np.array_equal(f["inputs"][()], in_process)
        k = in_process.shape[1]
        assert np.allclose(f["reference"][()], art.load("reference")[:, :k] + rest)
    assert ControllerServer(controller).hello()["steps"] == controller.reference.shape[1]


def test_a_recorded_plan_serves_a_controller_that_tracks_its_known_system(tmp_path):
    """Recordings of a known 2-state, 2-input system with a rest offset, one input never negative:
    the plan's control section (ERA r = 2, a recorded trial as the reference) gives a controller that
    `eelrom serve` serves; a plant simulating the true system over loopback gets the inputs the
    in-process controller gives, within u_max and the input's no-vacuum bound, and tracks."""
    from eelrom import stages
    from eelrom.config import load_plan
    from eelrom.control.metrics import tracking_error
    from eelrom.recordings import write_recording
    import yaml

    from eelrom.remote.client import Client, wait_for_server
    from eelrom.store import ArtifactStore

    rng = np.random.default_rng(1)
    a = np.array([[0.9, 0.2], [-0.2, 0.9]])
    b, c = np.array([[1.0, 0.3], [0.2, 1.0]]), rng.standard_normal((3, 2))
    offset = np.array([1.0, -2.0, 0.5])

    def simulate(u):
        x = np.zeros((2, u.shape[1]))
        for k in range(u.shape[1] - 1):
            x[:, k + 1] = a @ x[:, k] + b @ u[:, k]
        return c @ x + offset[:, None]

    for i in range(3):
        t = np.arange(300) * 0.01
        u = np.stack([2.0 + np.sin(2 * np.pi * (0.7 + i) * t) + 0.5 * rng.standard_normal(300),  # never below 0
                      np.sin(2 * np.pi * (1.3 + 0.5 * i) * t + i) + 0.5 * rng.standard_normal(300)])
        write_recording(tmp_path / f"run{i}.csv", u, simulate(u), 0.01)
    entries = [{"file": f"run{i}.csv", "inputs": ["u0", "u1"], "outputs": ["y0", "y1", "y2"]} for i in range(3)]
    plan = {"name": "rig", "simulate": {"recorded": entries},
            "train": {"lopinf": {"r": []}, "dmdc": {"r": []}, "era": {"r": [2], "trial_sets": [[1]]}},
            "control": {"controllers": [{"method": "era", "r": 2, "trials": [1]}], "feasible_trials": [3],
                        "horizon": 20}}
    (tmp_path / "rig.yaml").write_text(yaml.safe_dump(plan))
    assert run_cli("run", str(tmp_path / "rig.yaml"), "--store", str(tmp_path / "s"), "-q", cwd=tmp_path).returncode == 0
    p, st = load_plan(tmp_path / "rig.yaml"), ArtifactStore(tmp_path / "s")
    job = stages.select_control_run(p)
    controller = stages.deployed_controller(st, job)
    ref = controller.reference[:, :job.config["mpc"]["steps"] + 1]

    def loop(step):  # the true system under a controller given measured outputs
        x, us, ys = np.zeros(2), [], []
        for k in range(ref.shape[1]):
            y = c @ x + offset
            u = np.asarray(step(y, k), float)
            x = a @ x + b @ u
            us.append(u)
            ys.append(y - offset)
        return np.array(us).T, np.array(ys).T

    in_process, y_in = loop(lambda y, k: controller.step(y))
    e_r = tracking_error(ref, y_in, layout=(0, 1))
    u_max = float(np.abs(np.concatenate([st.open(stages.trial_job(p, 1).ref).load("inputs")], axis=1)).max())
    assert e_r < 0.05 and np.abs(in_process).max() <= u_max * (1 + 1e-9) and in_process[0].min() >= -1e-9
    # with no input or rate weight, an exact ROM tracks a feasible reference to round-off
    free = load_plan(tmp_path / "rig.yaml", ["control.input_weight_relative=0", "control.rate_weight_relative=0"])
    exact = stages.deployed_controller(st, stages.select_control_run(free))
    assert tracking_error(ref, loop(lambda y, k: exact.step(y))[1], layout=(0, 1)) < 1e-9
    endpoint = free_endpoint()
    server = subprocess.Popen([sys.executable, "-m", "eelrom.cli", "serve", str(tmp_path / "rig.yaml"), "--store",
                               str(tmp_path / "s"), "--endpoint", endpoint, "-q"], cwd=tmp_path,
                              env={**os.environ, "PYTHONPATH": str(ROOT)}, stdout=subprocess.PIPE,
                              stderr=subprocess.PIPE, text=True)
    try:
        client = Client(endpoint, timeout=30.0)
        hello = wait_for_server(client, 60.0)
        assert (hello["p"], hello["m"], hello["steps"]) == (3, 2, controller.reference.shape[1])
        served, _ = loop(lambda y, k: client.measure(y, k * 0.01, k)["u"])
        client.close()
    finally:
        server.terminate()
        _, err = server.communicate(timeout=30)
    assert np.abs(served - in_process).max() <= 1e-9 * u_max, err


def test_a_recorded_plan_of_exported_trials_serves_a_controller_to_the_fem_robot(trained, tmp_path):
    """The tiny plan's trials 40 and 17 exported (NPZ with states) and imported as a recorded plan
    whose control section names LOpInf r = 4 and recorded trial 2 (trial 17) as the reference, with
    the simulated robot's u_max and antagonistic pairs: `eelrom serve` serves its controller and
    `eelrom plant` runs the tiny plan's FEM robot against it over loopback, every reply in time, and
    the robot tracks the reference better than zero input would."""
    import yaml

    from eelrom import stages
    from eelrom.control.metrics import tracking_error

    plan, store = trained
    root = tmp_path / "store"
    shutil.copytree(store.root, root)
    sets = [a for s in TRAIN_SETS for a in ("--set", s)]
    tiny = str(ROOT / "pipelines" / "tiny.yaml")
    files = []
    for t in (40, 17):
        files.append(tmp_path / f"trial{t}.npz")
        assert run_cli("export", str(files[-1]), tiny, *sets, "--store", str(root), "--trial", str(t)).returncode == 0
    data = store.open(stages.trial_job(plan, 40).ref)
    rig = {"name": "rig", "simulate": {"recorded": [{"file": str(f)} for f in files]},
           "train": {"lopinf": {"r": [4], "trial_sets": [[1, 2]]}, "dmdc": {"r": []}, "era": {"r": []}},
           "control": {"controllers": [{"method": "lopinf", "r": 4, "trials": [1, 2]}], "feasible_trials": [2],
                       "steps": 20, "horizon": 10, "u_max": float(data.attrs["u_max"]),
                       "input_pairs": [[0, 1], [2, 3], [4, 5]]}}
    (tmp_path / "rig.yaml").write_text(yaml.safe_dump(rig))
    assert run_cli("run", str(tmp_path / "rig.yaml"), "--store", str(root), "-q").returncode == 0
    fem = dict(stages.control_experiments(plan))["equal"][0]  # lopinf r=4 on trial 17: the FEM robot to run
    endpoint = free_endpoint()
    server = subprocess.Popen([sys.executable, "-m", "eelrom.cli", "serve", str(tmp_path / "rig.yaml"), "--store",
                               str(root), "--endpoint", endpoint, "-q"], env={**os.environ, "PYTHONPATH": str(ROOT)},
                              stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        r = run_cli("plant", tiny, *sets, "--store", str(root), "--run", fem.ref.key, "--endpoint", endpoint,
                    "--no-pace", "--timeout", "30", "--log", str(tmp_path / "plant.npz"), timeout=300)
        assert r.returncode == 0, r.stdout + r.stderr
    finally:
        server.terminate()
        _, err = server.communicate(timeout=30)
    log = np.load(tmp_path / "plant.npz")
    assert not log["missed"].any() and not log["safe"].any(), err
    reference = store.open(stages.trial_job(plan, 17).ref)
    wanted = reference.load("outputs") - reference.load("neutral_output")[:, None]
    y = log["outputs"] - data.load("neutral_output")[:, None]
    k = min(y.shape[1], wanted.shape[1])
    assert tracking_error(wanted[:, :k], y[:, :k], layout=(1, 2)) < 1.0  # 0.96 over these 20 steps from rest
