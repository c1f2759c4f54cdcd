"""The eel testbench: mesh artifact contents, chamber bending, calibration, trial inputs."""

import os

import numpy as np
import pytest

from conftest import ROOT, run_cli
from eelrom import stages
from eelrom.config import TrialsConfig, load_plan
from eelrom.mesh.geometry import COUPLE, LAYER, chamber_boxes
from eelrom.fem.robot_mesh import tet_volumes
from eelrom.fem.pressure import cavity_volumes
from eelrom.fem.trials import (build_simulator, calibrate_high_amplitude, segment_bend_deg, trial_inputs,
                                 trial_parameters)
from eelrom.store import ArtifactStore

TINY = ROOT / "pipelines" / "tiny.yaml"


@pytest.fixture(scope="module")
def tiny(tiny_mesh_store, tiny_plan):
    art = ArtifactStore(tiny_mesh_store).open(stages.mesh_jobs(tiny_plan)[0].ref)
    return stages.load_mesh(art), tiny_plan


def test_mesh_artifact_has_regions_chambers_fixed_nodes_and_output_map(tiny):
    mesh, plan = tiny
    g = plan.mesh.geometry
    assert (tet_volumes(mesh.nodes, mesh.tets) > 0).all()
    assert set(np.unique(mesh.region)) == {0, 1, 2}
    cx = mesh.nodes[mesh.tets].mean(axis=1)
    assert all(any(lo - 1 <= c <= hi + 1 for lo, hi in g.couples) for c in cx[mesh.region == COUPLE, 0])
    assert np.abs(cx[mesh.region == LAYER, 2]).max() < g.layer_half_thickness + 1e-6
    # six closed cavities, each inside its chamber box, with outward (out-of-cavity) normals: positive volume
    vols = cavity_volumes(mesh.nodes.ravel(), mesh.tris, mesh.tri_chamber.astype(int), 6)
    assert (vols > 0).all()
    box = chamber_boxes(g)[0]
    box_volume = (box[1] - box[0]) * (box[3] - box[2]) * (box[5] - box[4])
    assert np.allclose(vols, vols[0], rtol=0.05) and 0.6 * box_volume < vols[0] < box_volume
    p = mesh.nodes[mesh.fixed_nodes]
    assert p[0, 1] > 0.9 * g.height / 2 and p[1, 1] < -0.9 * g.height / 2
    assert mesh.output_nodes.shape == (20, 20)
    assert mesh.output_points[0, 0] == 0 and mesh.output_points[-1, 0] == pytest.approx(-g.length)


def test_antagonistic_pressure_bends_toward_the_depressurized_side(tiny):
    mesh, plan = tiny
    sim = build_simulator(mesh, plan.simulate.material.params(), plan.simulate.integrator.params())
    for seg in (0, 2):
        u = np.zeros(6)
        u[2 * seg], u[2 * seg + 1] = 5.0, -5.0  # chamber 2i is on +z: +z side pushed, -z side pulled
        x = sim.static_solve(u, tol=1e-6)
        bend = segment_bend_deg(x, mesh, seg, plan.mesh.geometry.params())
        assert bend > 0.1, (seg, bend)  # positive: the posterior end turns toward -z, the depressurized side
        vols = cavity_volumes(x, mesh.tris, mesh.tri_chamber.astype(int), 6)
        vols0 = cavity_volumes(mesh.nodes.ravel(), mesh.tris, mesh.tri_chamber.astype(int), 6)
        assert vols[2 * seg] > vols0[2 * seg] and vols[2 * seg + 1] < vols0[2 * seg + 1]
        if seg == 0:  # the opposite sign bends the other way by about as much (small load)
            x_m = sim.static_solve(-u, tol=1e-6)
            assert segment_bend_deg(x_m, mesh, seg, plan.mesh.geometry.params()) == pytest.approx(-bend, rel=0.15)


def test_calibration_reaches_the_target_bend(tiny):
    mesh, plan = tiny
    sim = build_simulator(mesh, plan.simulate.material.params(), plan.simulate.integrator.params())
    out = calibrate_high_amplitude(sim, mesh, plan.mesh.geometry.params(), 3.0, step_deg=1.5)
    assert out["bend_deg"] == pytest.approx(3.0, abs=0.15)
    u = np.zeros(6)
    u[0], u[1] = out["amplitude_high"], -out["amplitude_high"]
    x = sim.static_solve(u, tol=1e-6)
    assert abs(segment_bend_deg(x, mesh, 0, plan.mesh.geometry.params())) == pytest.approx(out["bend_deg"], abs=0.05)


def test_table_one_inputs():
    cfg = TrialsConfig(amplitude_high=40.0).params()
    assert trial_parameters(1, cfg) == (0.1, ("L", 0, 0))
    assert trial_parameters(40, cfg) == (1.5, ("H", "H", "H"))
    assert trial_parameters(17, cfg) == (0.3, ("L", "L", "L"))
    assert trial_parameters(36, cfg) == (0.1, ("H", "H", "H"))
    u = trial_inputs(39, 40.0, cfg, 1000, 0.01)
    assert u.shape == (6, 1001)
    assert np.allclose(u[1::2], -u[0::2])
    t = np.arange(1001) * 0.01
    # the study's dataset: segment i lags segment i-1 by 120 deg, a wave running head to tail
    assert np.allclose(u[2], 40.0 * np.sin(2 * np.pi * 1.0 * t - 2 * np.pi / 3))
    assert np.allclose(u[4], 40.0 * np.sin(2 * np.pi * 1.0 * t - 4 * np.pi / 3))
    paper = trial_inputs(39, 40.0, TrialsConfig(amplitude_high=40.0, phases_deg=(0, 120, 240)).params(), 1000, 0.01)
    assert np.allclose(paper[2], 40.0 * np.sin(2 * np.pi * 1.0 * t + 2 * np.pi / 3))
    assert np.abs(u).max() <= 40.0 + 1e-12
    low = trial_inputs(4, 40.0, cfg, 100, 0.01)
    assert np.abs(low[0]).max() == pytest.approx(10.0, rel=1e-3) and not low[2:].any()


def test_tiny_trial_writes_a_complete_artifact(tmp_path, tiny_mesh_store):
    import shutil

    root = tmp_path / "s"
    shutil.copytree(tiny_mesh_store, root)
    r = run_cli("simulate", "--config", str(TINY), "--store", str(root), "--trials", "40", "--quiet")
    assert r.returncode == 0, r.stderr
    plan = load_plan(TINY, ["simulate.run_trials=[40]"])
    art = ArtifactStore(root).open(stages.stage_jobs(plan, "simulate")["simulate"][0].ref)
    n = art.load("neutral_state").size
    assert art.array("states").shape == (n, 21) and art.array("inputs").shape == (6, 21)
    assert art.array("outputs").shape == (40, 21)
    assert np.allclose(art.load("states")[:, 0], art.load("neutral_state"))
    assert art.attrs["trial"] == 40 and art.attrs["amplitude_high"] == 10.0
    assert art.attrs["solver"]["max_relative_residual"] <= 1e-8
    assert np.abs(art.load("outputs")[1::2, -1]).max() > 0  # it moved laterally
    threads = art.attrs["meta"]["mkl_threads"]  # PARDISO's threads, chosen from the free cores (None: superlu)
    assert threads is None or 1 <= threads <= os.cpu_count()


@pytest.mark.parametrize("override, fragment", [
    ("simulate.material.young_layer=-5", "young_layer"),
    ("simulate.integrator.dt=0", "dt"),
    ("simulate.material.poisson=0.5", "poisson"),
    ("simulate.trials.amplitude_high=900", "pressure_limit"),
])
def test_impossible_simulation_values_are_refused(tmp_path, override, fragment):
    r = run_cli("simulate", "--config", str(TINY), "--set", override, "--store", str(tmp_path / "s"))
    assert r.returncode == 2 and fragment in r.stderr and "Traceback" not in r.stderr


def test_diverging_trial_names_trial_step_and_remedy(tmp_path, tiny_mesh_store):
    import shutil

    root = tmp_path / "s"
    shutil.copytree(tiny_mesh_store, root)
    r = run_cli("simulate", "--config", str(TINY), "--store", str(root), "--trials", "40", "--quiet",
                "--set", "trials.amplitude_high=400", "--set", "steps=60")
    assert r.returncode == 1
    assert "trial 40 diverged at step" in r.stderr and "lower" in r.stderr and "Traceback" not in r.stderr
    assert not any(p.name.startswith(".tmp") for p in (root / "simulate").iterdir())


def test_ribbed_chambers_are_slots_with_the_slot_fraction_of_the_smooth_volume(tiny):
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    from eelrom.config import GeometryConfig, MeshConfig
    from eelrom.mesh.geometry import build_mesh

    smooth, _ = tiny
    g = GeometryConfig(chamber_ribs=3, rib_thickness=15.0)
    mesh = build_mesh(g.params(), MeshConfig(size=90.0, size_chamber=30.0).params())
    vols = cavity_volumes(mesh.nodes.ravel(), mesh.tris, mesh.tri_chamber.astype(int), 6)
    vols0 = cavity_volumes(smooth.nodes.ravel(), smooth.tris, smooth.tri_chamber.astype(int), 6)
    slot_fraction = (g.chamber_length - 3 * 15.0) / g.chamber_length
    assert np.allclose(vols, slot_fraction * vols0, rtol=0.03)
    for c in range(6):  # each chamber is 4 separate slots
        tris = mesh.tris[mesh.tri_chamber == c]
        edges = np.concatenate([tris[:, [0, 1]], tris[:, [1, 2]], tris[:, [2, 0]]])
        graph = coo_matrix((np.ones(len(edges)), (edges[:, 0], edges[:, 1])), shape=(len(mesh.nodes),) * 2)
        n_parts, labels = connected_components(graph, directed=False)
        assert len(np.unique(labels[np.unique(tris)])) == 4


def test_segment_bend_is_the_rotation_of_the_posterior_couple_relative_to_the_anterior_end(tiny):
    """Closed form: rotating segment 1's couple rigidly by theta in the x-z plane (from +x toward +z)
    reads theta; a rigid rotation of the whole body reads zero."""
    mesh, plan = tiny
    g = plan.mesh.geometry
    nodes = mesh.nodes
    clo, chi = g.couples[0]
    back = (nodes[:, 0] >= clo) & (nodes[:, 0] <= chi)

    def rotated(x, theta, centre):
        c, s = np.cos(theta), np.sin(theta)
        out = x.copy()
        dx, dz = x[:, 0] - centre[0], x[:, 2] - centre[2]
        out[:, 0], out[:, 2] = centre[0] + c * dx - s * dz, centre[2] + s * dx + c * dz
        return out

    for deg in (-20.0, 5.0, 35.0):
        x = nodes.copy()
        x[back] = rotated(nodes[back], np.radians(deg), nodes[back].mean(0) + [10.0, 0.0, 3.0])
        assert segment_bend_deg(x.ravel(), mesh, 0, g) == pytest.approx(deg, abs=1e-9)
        whole = rotated(nodes, np.radians(deg), np.array([-300.0, 0.0, 20.0]))
        assert segment_bend_deg(whole.ravel(), mesh, 0, g) == pytest.approx(0.0, abs=1e-9)


def test_amplitude_high_auto_calibrates_through_the_simulate_stage(tmp_path, tiny_mesh_store):
    """The setting every real plan uses: the simulate stage makes the calibration artifact first, the
    trial's amplitude is its A_H, and A_H's static load bends segment 1 by the target."""
    import shutil

    from eelrom.parallel import Executor
    from eelrom.stages import load_mesh

    root = tmp_path / "s"
    shutil.copytree(tiny_mesh_store, root)
    plan = load_plan(TINY, ["simulate.trials.amplitude_high=auto", "simulate.trials.target_bend_deg=3.0",
                            "simulate.run_trials=[39]", "simulate.steps=5"])
    store = ArtifactStore(root)
    with Executor(quiet=True) as ex:
        stages.run_stage("simulate", plan, store, ex, quiet=True)
    cal = store.open(stages.calibration_job(plan).ref).attrs["calibration"]
    trial = store.open(stages.trial_job(plan, 39).ref)
    a_h = cal["amplitude_high"]
    assert trial.attrs["amplitude_high"] == pytest.approx(a_h)
    assert trial.attrs["u_max"] == pytest.approx(plan.simulate.trials.umax_ratio * a_h)
    assert np.abs(trial.load("inputs")).max() <= a_h * (1 + 1e-12)  # trial 39: H on all segments
    mesh = load_mesh(store.open(stages.mesh_jobs(plan)[0].ref))
    sim = build_simulator(mesh, plan.simulate.material.params(), plan.simulate.integrator.params())
    x = sim.static_solve(np.array([a_h, -a_h, 0, 0, 0, 0]), tol=1e-6)
    assert abs(segment_bend_deg(x, mesh, 0, plan.mesh.geometry.params())) == pytest.approx(3.0, abs=0.1)


def test_mesh_preset_and_export_write_a_mesh_meshio_reads(tmp_path):
    import meshio

    out = tmp_path / "eel.vtu"
    r = run_cli("mesh", "--preset", "tiny", "--store", str(tmp_path / "s"), "--export", str(out))
    assert r.returncode == 0, r.stderr
    m = meshio.read(out)
    assert m.points.shape[1] == 3 and sum(len(c.data) for c in m.cells if c.type == "tetra") > 100
    bad = run_cli("mesh", "--preset", "huge", "--store", str(tmp_path / "s"))
    assert bad.returncode == 1 and "mesh preset 'huge' does not exist" in bad.stderr


def test_the_quick_mesh_has_no_needle_elements_in_the_tapered_tail():
    """The taper's flat spline faces get interior nodes, so no element spans the tail."""
    from eelrom.mesh.geometry import build_mesh

    cfg = load_plan(None, ["mesh.base=mesh/quick"]).mesh
    mesh = build_mesh(cfg.geometry.params(), cfg.params())
    p = mesh.nodes[mesh.tets]
    longest = max(np.linalg.norm(p[:, a] - p[:, b], axis=1).max() for a in range(4) for b in range(a))
    assert longest <= 3 * cfg.size
    assert mesh.quality.min() > 0.01
