"""Robot files: the schema, the CAD and volume-mesh sources, their keys, and every bad input."""

from __future__ import annotations

import re
import shutil
from pathlib import Path

import numpy as np
import pytest
import trimesh
import yaml

from conftest import ROOT, run_cli
from eelrom.config import load_plan
from eelrom.errors import ConfigError, RobotFileError
from eelrom.mesh.from_file import build_robot
from eelrom.fem.pressure import cavity_volumes
from eelrom.fem.robot_mesh import tet_volumes
from eelrom.mesh.robot_file import load_robot_file, robot_digest

FINGER = ROOT / "examples" / "finger"
SILICONE = {"young": 600.0, "poisson": 0.45, "density": 1070.0}


def _box(lo, hi) -> trimesh.Trimesh:
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    return trimesh.creation.box(extents=hi - lo, transform=trimesh.transformations.translation_matrix((lo + hi) / 2))


def _robot(tmp: Path, parts: dict, chambers: dict, **over) -> Path:
    """A robot file in ``tmp`` from STL boxes: parts {name: (lo, hi)} and chambers {name: (lo, hi)}."""
    tmp.mkdir(parents=True, exist_ok=True)
    for name, (lo, hi) in {**parts, **chambers}.items():
        _box(lo, hi).export(tmp / f"{name}.stl")
    data = {"name": "block", "units": "mm",
            "parts": [{"file": f"{n}.stl", "region": n, "material": SILICONE} for n in parts],
            "chambers": [{"name": n, "file": f"{n}.stl"} for n in chambers],
            "inputs": [{"chambers": list(chambers)}],
            "fixed": {"plane": {"axis": "x", "side": "min"}},
            "outputs": {"centerline": {"n": 4, "axis": "x", "start": "min"}},
            "mesh": {"size": 4.0}}
    data.update(over)
    path = tmp / "robot.yaml"
    path.write_text(yaml.safe_dump(data))
    return path


BLOCK = {"body": ((0, -5, -5), (40, 5, 5))}
CAVITY = {"c": ((10, -2, -2), (30, 2, 2))}


@pytest.fixture(scope="module")
def finger_parts(tmp_path_factory) -> Path:
    """The finger example's robot file with its STEP parts, as `eelrom example finger` writes them."""
    d = tmp_path_factory.mktemp("finger")
    r = run_cli("example", "finger", str(d))
    assert r.returncode == 0, r.stderr
    for name in ("robot.yaml", "plan.yaml"):
        assert (d / name).read_text() == (FINGER / name).read_text()
    (d / "plan.yaml").write_text("name: edited\n")
    again = run_cli("example", "finger", str(d))
    assert again.returncode == 0 and "kept" in again.stdout and (d / "plan.yaml").read_text() == "name: edited\n"
    shutil.copy(FINGER / "plan.yaml", d / "plan.yaml")
    return d


@pytest.fixture(scope="module")
def finger(finger_parts):
    return build_robot(finger_parts / "robot.yaml")


def test_finger_from_step_parts_has_exact_regions_cavities_and_selections(finger):
    """Region volumes are the CAD's (boxes: the mesh is exact), both cavities (one cut in the body part,
    one left for the mesh stage to cut) are closed with walls pointing out of the cavity, and the
    fixed set and output points are where the robot file says."""
    m = finger
    assert m.region_names == ("silicone", "layer", "clamp")
    vol = np.bincount(m.region, weights=tet_volumes(m.nodes, m.tets))
    body, pocket, chamber = 80 * 16 * 18, 76 * 12 * 2.5, 32 * 10 * 8.5
    assert vol == pytest.approx([body - pocket - 2 * chamber, pocket, 6 * 20 * 22], rel=1e-9)
    cav = cavity_volumes(m.nodes.ravel(), m.tris, m.tri_chamber.astype(int), 2)
    assert cav == pytest.approx([chamber, chamber], rel=1e-9)
    assert m.chamber_inputs.tolist() == [[1.0], [1.0]] and m.input_lower.tolist() == [0.0]
    assert np.allclose(m.nodes[m.fixed_nodes, 0], -6.0) and len(m.fixed_nodes) > 10
    assert m.output_points.shape == (8, 3) and m.output_points[[0, -1], 0].tolist() == [-6.0, 80.0]
    assert m.materials[:, 2] == pytest.approx(vol * np.array([1070, 1200, 1250]) * 1e-9, rel=1e-9)


def test_mesh_key_covers_file_content_and_not_location(finger_parts, tmp_path):
    key = robot_digest(finger_parts / "robot.yaml")
    moved = tmp_path / "elsewhere"
    shutil.copytree(finger_parts, moved)
    assert robot_digest(moved / "robot.yaml") == key
    step = moved / "parts" / "plate.step"
    step.write_bytes(step.read_bytes().replace(b"76.", b"75.", 1))
    assert robot_digest(moved / "robot.yaml") != key
    text = (moved / "robot.yaml").read_text()
    (moved / "robot.yaml").write_text(text.replace("young: 600", "young: 650"))
    assert robot_digest(moved / "robot.yaml") != key


def test_a_cavity_in_a_block_from_closed_surfaces(tmp_path):
    """STL parts become solids: a block with one chamber inside, meshed and its cavity exact."""
    m = build_robot(_robot(tmp_path, BLOCK, CAVITY))
    assert cavity_volumes(m.nodes.ravel(), m.tris, m.tri_chamber.astype(int), 1) == pytest.approx([20 * 4 * 4])
    assert tet_volumes(m.nodes, m.tets).sum() == pytest.approx(40 * 10 * 10 - 20 * 4 * 4)


def _obj_split_at_seams(mesh: trimesh.Trimesh, path: Path) -> None:
    """``mesh`` as an OBJ whose every face corner has its own texture coordinate, as an exporter
    writes a textured surface: read corner by corner, no two faces share a vertex."""
    lines = [f"v {x:.17g} {y:.17g} {z:.17g}" for x, y, z in mesh.vertices]
    for i, face in enumerate(mesh.faces):
        lines += [f"vt {i / len(mesh.faces):.6f} {j / 3:.6f}" for j in range(3)]
    lines += ["f " + " ".join(f"{v + 1}/{3 * i + j + 1}" for j, v in enumerate(face)) for i, face in enumerate(mesh.faces)]
    path.write_text("\n".join(lines) + "\n")


def test_an_obj_chamber_split_at_texture_seams_is_merged_by_position(tmp_path):
    path = _robot(tmp_path, BLOCK, CAVITY)
    split = trimesh.load(str(tmp_path / "c.stl"), force="mesh")
    _obj_split_at_seams(split, tmp_path / "c.obj")
    assert len(trimesh.load(str(tmp_path / "c.obj"), force="mesh", process=True).vertices) == 36  # split as read
    robot = yaml.safe_load(path.read_text())
    robot["chambers"] = [{"name": "c", "file": "c.obj"}]
    path.write_text(yaml.safe_dump(robot))
    m = build_robot(path)
    assert cavity_volumes(m.nodes.ravel(), m.tris, m.tri_chamber.astype(int), 1) == pytest.approx([20 * 4 * 4])


def test_volume_mesh_with_chamber_surfaces_matches_the_cad_path(finger, tmp_path):
    """The SOFA convention (a volume mesh and one closed STL per chamber): the walls located on the
    mesh give the same cavity volumes and total pressure load as the CAD path."""
    import meshio

    from eelrom.fem.pressure import pressure_force

    m = finger
    phys = (m.region + 1).astype(int)
    meshio.write(tmp_path / "finger.msh", meshio.Mesh(
        m.nodes, [("tetra", m.tets)], cell_data={"gmsh:physical": [phys], "gmsh:geometrical": [phys]},
        field_data={n: np.array([i + 1, 3]) for i, n in enumerate(m.region_names)}), file_format="gmsh22",
        binary=False)
    for c, name in enumerate(m.chamber_names):
        # a separate tessellation of the cavity surface: the box's 12 triangles
        lo, hi = m.nodes[m.tris[m.tri_chamber == c]].reshape(-1, 3).min(0), m.nodes[m.tris[m.tri_chamber == c]].reshape(-1, 3).max(0)
        _box(lo, hi).export(tmp_path / f"{name}.stl")
    robot = yaml.safe_load((FINGER / "robot.yaml").read_text())
    del robot["parts"]
    robot["volume_mesh"] = {"file": "finger.msh", "regions": {p: SILICONE for p in m.region_names}}
    robot["chambers"] = [{"name": n, "file": f"{n}.stl"} for n in m.chamber_names]
    (tmp_path / "robot.yaml").write_text(yaml.safe_dump(robot, sort_keys=False))
    v = build_robot(tmp_path / "robot.yaml")
    assert len(v.nodes) == len(m.nodes) and v.region_names == m.region_names
    # the imported elements' quality is what gmsh gave the same elements when it made them
    assert len(v.quality) == len(v.tets) and np.allclose(np.sort(v.quality), np.sort(m.quality), atol=1e-9)
    cav = cavity_volumes(v.nodes.ravel(), v.tris, v.tri_chamber.astype(int), 2)
    assert cav == pytest.approx(cavity_volumes(m.nodes.ravel(), m.tris, m.tri_chamber.astype(int), 2), rel=1e-9)
    for c in range(2):
        load = [np.abs(pressure_force(mm.nodes.ravel(), mm.tris[mm.tri_chamber == c], np.ones((mm.tri_chamber == c).sum()),
                                      mm.n_dof)).sum() for mm in (m, v)]
        assert load[1] == pytest.approx(load[0], rel=1e-9)


@pytest.mark.parametrize("case, match", [
    ("open", "is not closed: 3 edges have one face, e.g. the edge at"),
    ("outside", "chamber c is not inside the body"),
    ("touching", "chambers c and d (touch|overlap)"),
    ("overlap", "overlap"),
    ("gap", "falls into 2 pieces"),
    ("no_fixed", "the fixed box .* holds no node"),
    ("far_point", "output point .* outside the body"),
    ("unit", "the body is 0.04 mm long in units mm; if its files are in m, set units: m"),
])
def test_bad_geometry_is_one_sentence(tmp_path, case, match):
    parts, chambers, over = dict(BLOCK), dict(CAVITY), {}
    if case == "open":
        mesh = _box(*CAVITY["c"])
        mesh.update_faces(np.arange(len(mesh.faces)) != 0)
        _robot(tmp_path, parts, chambers)
        mesh.export(tmp_path / "c.stl")
        path = tmp_path / "robot.yaml"
    else:
        if case == "outside":
            chambers = {"c": ((10, -2, -2), (45, 2, 2))}
        elif case == "touching":
            chambers = {"c": ((10, -2, -2), (20, 2, 2)), "d": ((20, -2, -2), (30, 2, 2))}
        elif case == "overlap":
            parts = {"body": ((0, -5, -5), (40, 5, 5)), "plate": ((30, -5, -5), (50, 5, 5))}
        elif case == "gap":
            parts = {"body": ((0, -5, -5), (40, 5, 5)), "tip": ((41, -5, -5), (50, 5, 5))}
        elif case == "no_fixed":
            over = {"fixed": {"box": {"min": [100, 100, 100], "max": [101, 101, 101]}}}
        elif case == "far_point":
            over = {"outputs": {"points": [[0, 0, 0], [200, 0, 0]]}}
        elif case == "unit":
            parts = {"body": ((0, -0.005, -0.005), (0.04, 0.005, 0.005))}
            chambers = {"c": ((0.01, -0.002, -0.002), (0.03, 0.002, 0.002))}
            over = {"mesh": {"size": 0.004}}
        path = _robot(tmp_path, parts, chambers, **over)
        if case == "touching":
            data = yaml.safe_load(path.read_text())
            data["inputs"] = [{"chambers": ["c"]}, {"chambers": ["d"]}]
            path.write_text(yaml.safe_dump(data))
    with pytest.raises(RobotFileError, match=match):
        build_robot(path)


def test_an_assembly_the_mesher_refuses_names_its_surfaces_and_the_setting(tmp_path):
    """A tip part tilted by 1e-4 deg about its bottom edge: its face and the body's nearly coincide
    and cross. Unfused (tolerance 1e-9 mm), the mesher refuses the overlapping facets; the default
    tolerance fuses them and the same files mesh."""
    import math

    tip = ((40, -5, -5), (50, 5, 5))
    path = _robot(tmp_path, {**BLOCK, "tip": tip}, CAVITY, mesh={"size": 4.0, "tolerance": 1e-9})
    tilted = _box(*tip)
    tilted.apply_transform(trimesh.transformations.rotation_matrix(math.radians(-1e-4), [0, 1, 0], point=[40, 0, -5]))
    tilted.export(tmp_path / "tip.stl")
    with pytest.raises(RobotFileError, match=r"gmsh could not mesh block \(.*overlapping facets.*\) at surface \d+ "
                       r"\(.*tip\.stl.*near \(40, -5, -5\)\).*mesh\.tolerance \(1e-09 mm\)"):
        build_robot(path)
    data = yaml.safe_load(path.read_text())
    data["mesh"].pop("tolerance")
    path.write_text(yaml.safe_dump(data))
    m = build_robot(path)
    assert sorted(set(m.region_names)) == ["body", "tip"]
    assert tet_volumes(m.nodes, m.tets).sum() == pytest.approx(50 * 10 * 10 - 20 * 4 * 4, rel=1e-6)


def test_bad_volume_meshes_are_refused(finger, tmp_path):
    import meshio

    m = finger
    tets = m.tets.copy()
    tets[:3] = tets[:3][:, [1, 0, 2, 3]]  # three inverted elements
    meshio.write(tmp_path / "bad.vtu", meshio.Mesh(m.nodes, [("tetra", tets)]))
    robot = {"name": "bad", "units": "mm", "volume_mesh": {"file": "bad.vtu", "regions": {"all": SILICONE}},
             "chambers": [{"name": "c", "file": "c.stl"}], "inputs": [{"chambers": ["c"]}],
             "fixed": {"plane": {"axis": "x", "side": "min"}},
             "outputs": {"points": [[80, 0, 0]]}, "mesh": {"size": 4}}
    _box((6, -5, -1.5), (38, 5, 7)).export(tmp_path / "c.stl")
    (tmp_path / "robot.yaml").write_text(yaml.safe_dump(robot, sort_keys=False))
    with pytest.raises(RobotFileError, match="3 of .* tetrahedra are inverted"):
        build_robot(tmp_path / "robot.yaml")
    flat = m.tets.copy()
    flat[0, 3] = flat[0, 2]
    meshio.write(tmp_path / "bad.vtu", meshio.Mesh(m.nodes, [("tetra", flat)]))
    with pytest.raises(RobotFileError, match="1 tetrahedra are degenerate"):
        build_robot(tmp_path / "robot.yaml")
    meshio.write(tmp_path / "bad.vtu", meshio.Mesh(m.nodes, [("tetra", m.tets)]))
    _box((100, -5, -1.5), (120, 5, 7)).export(tmp_path / "c.stl")
    with pytest.raises(RobotFileError, match="is not a cavity of the volume mesh"):
        build_robot(tmp_path / "robot.yaml")


@pytest.mark.parametrize("edit, match", [
    (lambda d: d.pop("fixed"), "fixed"),
    (lambda d: d.update(colour="red"), "unknown config key 'colour'"),
    (lambda d: d["inputs"].append({"chambers": ["nope"]}), "inputs name chambers \\['nope'\\]"),
    (lambda d: d["chambers"][0].update(file="missing.stl"), "chamber file missing.stl does not exist"),
    (lambda d: d.update(antagonistic=[[0, 0]]), "antagonistic pairs must be distinct"),
    (lambda d: d["parts"][0].update(file="body.dwg"), "body.dwg: need a CAD solid or a closed surface"),
])
def test_bad_robot_files_are_config_errors(tmp_path, edit, match):
    path = _robot(tmp_path, BLOCK, CAVITY)
    data = yaml.safe_load(path.read_text())
    edit(data)
    path.write_text(yaml.safe_dump(data))
    with pytest.raises(ConfigError, match=match):
        load_robot_file(path)


def test_bad_robot_file_through_the_cli_is_one_line_and_exit_2(tmp_path):
    _robot(tmp_path, BLOCK, {"c": ((10, -2, -2), (45, 2, 2))})
    plan = tmp_path / "plan.yaml"
    plan.write_text(yaml.safe_dump({"mesh": {"robot": "robot.yaml"}}))
    store = tmp_path / "store"
    r = run_cli("mesh", "--config", str(plan), "--store", str(store))
    assert r.returncode == 2
    lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and "chamber c is not inside the body" in lines[0], r.stderr
    assert not any(p.is_dir() and any(p.iterdir()) for p in store.glob("mesh/*")) if store.exists() else True
    (tmp_path / "c.stl").write_text("solid nothing\nendsolid\n")
    r = run_cli("mesh", "--config", str(plan), "--store", str(store))
    assert r.returncode == 2 and "holds no triangles" in r.stderr


def test_a_one_input_robot_runs_from_cad_to_a_tracking_controller(finger_parts, tmp_path):
    """The finger (m = 1 input, p = 16 outputs, a clamped face) through calibration, trials, the three
    ROM methods, estimation and MPC, from its STEP parts with no code, on a coarse mesh."""
    from eelrom import stages
    from eelrom.config import load_plan
    from eelrom.store import ArtifactStore

    robot = (finger_parts / "robot.yaml").read_text().replace("size: 4.0", "size: 6.0")
    (finger_parts / "coarse.yaml").write_text(robot)
    plan = yaml.safe_load((finger_parts / "plan.yaml").read_text())
    plan["mesh"]["robot"] = "coarse.yaml"
    plan["simulate"]["steps"] = 80
    plan["train"] = {"lopinf": {"r": [4], "trial_sets": [[9]]}, "dmdc": {"r": [4], "trial_sets": [[9]]},
                     "era": {"r": [4], "trial_sets": [[9]]}}
    plan["control"].update(horizon=20, feasible_trials=[5])
    (finger_parts / "coarse-plan.yaml").write_text(yaml.safe_dump(plan, sort_keys=False))
    store = tmp_path / "store"
    r = run_cli("run", str(finger_parts / "coarse-plan.yaml"), "--store", str(store), "--out", str(tmp_path / "report"),
                "-q", timeout=1800)
    assert r.returncode == 0, r.stderr[-2000:]
    p = load_plan(finger_parts / "coarse-plan.yaml")
    st = ArtifactStore(store)
    cal = st.open(stages.calibration_job(p).ref).attrs["calibration"]
    assert cal["achieved"] == pytest.approx(3.0, rel=0.02) and cal["amplitude_high"] > 0
    trial = st.open(stages.trial_job(p, 3).ref)
    assert trial.load("inputs").shape == (1, 81) and trial.load("outputs").shape == (16, 81)
    assert trial.load("inputs").min() >= 0.0  # the schedule's offset keeps the chambers out of vacuum
    runs = {a.attrs["controller"]["method"]: a for a in (st.open(j.ref) for j in stages.control_jobs(p)[2])}
    assert runs["lopinf"].load("inputs").shape[0] == 1 and runs["lopinf"].load("inputs").min() >= -1e-12
    # trained on the 4 Hz trial, every ROM tracks (zero input: e_r 1); on this coarse mesh LOpInf best
    assert runs["lopinf"].attrs["e_r"] < 0.15 and max(a.attrs["e_r"] for a in runs.values()) < 0.3
    assert all(np.isfinite(a.attrs["e_r"]) and a.attrs["failures"] == 0 for a in runs.values())
    assert (tmp_path / "report" / "index.html").is_file()
    from eelrom.report.build import _point_names

    names = _point_names(p, stages.load_mesh(st.open(stages.mesh_jobs(p)[0].ref)))  # the time series' titles
    assert list(names) == [0, 4, 7] and all(v.startswith("(") and v.endswith(") mm") for v in names.values())


def test_the_eel_as_step_parts_and_as_sofa_files_matches_the_parametric_mesh(tmp_path):
    """The round trip of docs/robot-file.md on the tiny mesh: the eel exported as STEP parts and
    imported back has the parametric mesh's region volumes (0.5%) and segment bend (5%: at the tiny
    mesh's 1,470 nodes another tessellation of the same solids, as OpenCASCADE may give on another
    CPU, moves the bend by a few percent); its SOFA files (volume mesh + separately tessellated
    chamber STLs) the CAD path's cavities and loads (1%)."""
    from eelrom.mesh.examples import eel_round_trip

    r = eel_round_trip(load_plan(None, ["mesh.base=mesh/tiny"]).mesh.params(), tmp_path, target_deg=3.0)
    assert max(r["region_rel"]) < 5e-3 and r["cavity_cad_rel"] < 1e-2
    assert r["bend_param"] == pytest.approx(3.0, abs=0.05) and r["bend_rel"] < 5e-2
    assert r["cavity_sofa_rel"] < 1e-2 and r["load_sofa_rel"] < 1e-2


@pytest.mark.parametrize("example", ["eel", "eel-sofa"])
def test_the_eel_example_plans_run_on_the_tiny_mesh(example, tmp_path):
    """examples/eel-cad and examples/eel-sofa as their comments say (`eelrom example ...`, then
    `eelrom run`), on the tiny mesh and short runs: six inputs in three antagonistic pairs, the
    dorsal (x, z) centerline, the ROMs and a best-case controller."""
    from eelrom import stages
    from eelrom.config import load_plan
    from eelrom.store import ArtifactStore

    folder = {"eel": "eel-cad", "eel-sofa": "eel-sofa"}[example]
    work = tmp_path / folder
    r = run_cli("example", example, str(work), "--preset", "tiny")
    assert r.returncode == 0, r.stderr[-2000:]
    assert (work / "plan.yaml").read_text() == (ROOT / "examples" / folder / "plan.yaml").read_text()
    plan = yaml.safe_load((work / "plan.yaml").read_text())
    plan["simulate"]["steps"] = 150
    plan["simulate"]["trials"]["amplitude_high"] = 20.0  # the tiny mesh's smooth chambers: 3 deg at 25 kPa
    plan["train"] = {"lopinf": {"r": [6], "trial_sets": [[40, 17]]}, "dmdc": {"r": [6], "trial_sets": [[40, 17]]},
                     "era": {"r": [6], "trial_sets": [[40]]}}
    plan["control"].update(horizon=20, controllers=[{"method": "lopinf", "r": 6, "trials": [40, 17]}])
    if example == "eel":  # the gaits on a robot file's robot: along its chain of output points
        plan["control"].update(steps=30, feasible_steps=130, physical={"wavenumber": [1.0], "profile": ["B"]}, experiments=[
            {"name": "feasible"}, {"name": "bio", "reference": "bio",
                                   "bio": {"alpha": [1.0], "frequency": [1.0], "wavenumber": [1.0]}},
            {"name": "physical", "reference": "physical"}])
    (work / "plan.yaml").write_text(yaml.safe_dump(plan, sort_keys=False))
    store = tmp_path / "store"
    r = run_cli("run", str(work / "plan.yaml"), "--store", str(store), "--out", str(tmp_path / "report"), "-q",
                timeout=1800)
    assert r.returncode == 0, r.stderr[-2000:]
    p, st = load_plan(work / "plan.yaml"), ArtifactStore(store)
    mesh = st.open(stages.mesh_jobs(p)[0].ref)
    assert mesh.load("chamber_inputs").shape == (6, 6) and mesh.load("input_pairs").tolist() == [[0, 1], [2, 3], [4, 5]]
    trial = st.open(stages.trial_job(p, 40).ref)
    assert trial.load("inputs").shape == (6, 151) and trial.load("outputs").shape == (40, 151)
    u = trial.load("inputs")
    assert np.allclose(u[1], -u[0]) and 0 < np.abs(u).max() <= 20.0 * (1 + 1e-9)
    runs = {j.config["reference"]["kind"]: st.open(j.ref) for j in stages.control_jobs(p)[2]}
    assert runs["feasible"].attrs["e_r"] < 0.5
    assert (tmp_path / "report" / "index.html").is_file()
    if example == "eel":
        # the robot file's eel asks of its points what the gaits ask of the parametric eel's (the
        # physical recipe on the study's body plan: a robot file has no couples to place its arcs)
        from eelrom.control import references as refs
        from eelrom.stages.control_runs import control_reference

        geometry = load_plan(None, ["mesh.base=mesh/tiny"]).mesh.geometry
        for kind, run in runs.items():
            ref, spec = run.load("reference"), run.attrs["reference_spec"]
            if kind == "bio":
                eel = control_reference(spec, None, None, ref.shape[1], 0.01, geometry)
            elif kind == "physical":
                eel = refs.physical_reference(ref.shape[1], 0.01, wavenumber=1.0, profile="B", frequency=spec["frequency"],
                                              lag=spec["lag"]) - refs.neutral_output()[:, None]
            else:
                continue
            assert ref.shape == eel.shape == (40, 31) and np.isfinite(run.attrs["e_r"])
            assert np.abs(ref[1::2] - eel[1::2]).max() < 0.03 * np.abs(eel[1::2]).max()  # z, within 3%
            assert np.abs(ref[0::2] - eel[0::2]).max() < 1.0  # x, within 1 mm


def test_schedule_trials_are_keyed_by_their_own_entry_and_csv_content(tmp_path):
    from eelrom import stages
    from eelrom.config import load_plan
    from eelrom.fem.trials import csv_inputs

    t = np.arange(5) * 0.01
    (tmp_path / "u.csv").write_text("time,u0\n0,0\n0.02,2\n0.05,2\n")
    assert csv_inputs(str(tmp_path / "u.csv"), t, 1, 1).tolist() == [[0.0, 1.0, 2.0, 2.0, 2.0]]
    with pytest.raises(Exception, match="covers 0..0.05 s but the trial runs 0..0.06 s"):
        csv_inputs(str(tmp_path / "u.csv"), np.arange(7) * 0.01, 1, 1)
    robot = _robot(tmp_path, BLOCK, CAVITY)
    plan = {"mesh": {"robot": robot.name}, "simulate": {"steps": 4, "trials": {"amplitude_high": 2.0, "schedule": [
        {"frequency": 1.0, "amplitude": [1.0]}, {"csv": "u.csv"}]}}}
    (tmp_path / "plan.yaml").write_text(yaml.safe_dump(plan))
    keys = [stages.trial_job(load_plan(tmp_path / "plan.yaml"), n).ref.key for n in (1, 2)]
    plan["simulate"]["trials"]["schedule"].append({"frequency": 2.0, "amplitude": [0.5]})
    (tmp_path / "plan.yaml").write_text(yaml.safe_dump(plan))
    assert [stages.trial_job(load_plan(tmp_path / "plan.yaml"), n).ref.key for n in (1, 2)] == keys
    (tmp_path / "u.csv").write_text("time,u0\n0,0\n0.02,3\n0.05,2\n")
    assert stages.trial_job(load_plan(tmp_path / "plan.yaml"), 2).ref.key != keys[1]


def test_a_robot_file_that_does_not_parse_and_a_surface_that_is_not_manifold(tmp_path):
    path = _robot(tmp_path, BLOCK, CAVITY)
    path.write_text("name: [unclosed\n")
    with pytest.raises(ConfigError, match="is not valid YAML"):
        load_robot_file(path)
    a, b = _box((0, 0, 0), (1, 1, 1)), _box((1, 1, 0), (2, 2, 1))  # two cubes sharing only an edge
    both = trimesh.Trimesh(np.vstack([a.vertices, b.vertices]), np.vstack([a.faces, b.faces + len(a.vertices)]))
    both.merge_vertices()
    both.export(tmp_path / "c.stl")
    _robot(tmp_path / "x", BLOCK, CAVITY)
    shutil.copy(tmp_path / "c.stl", tmp_path / "x" / "c.stl")
    with pytest.raises(RobotFileError, match="is not manifold: 1 edges have more than two faces"):
        build_robot(tmp_path / "x" / "robot.yaml")


def _step_assembly(path: Path, boxes: dict, inches: bool = False) -> None:
    """One STEP file with a named solid per box {name: (lo, hi)}, as CAD programs export an assembly
    (the product names are the solids' names); ``inches``: its header's length unit is the inch."""
    from eelrom.mesh.examples import write_parts

    def build(occ):
        for lo, hi in boxes.values():
            occ.addBox(*lo, *(b - a for a, b in zip(lo, hi)))

    write_parts({path.stem: build}, path.parent)
    text = path.read_text()
    products = sorted(set(re.findall(r"PRODUCT\('([^']*\.\d+)'", text)), key=lambda n: int(n.rsplit(".", 1)[1]))
    for label, name in zip(products, boxes):
        text = text.replace(f"'{label}'", f"'{name}'")
    if inches:  # a conversion-based unit in every context, as CAD programs write a part drawn in inches
        def inch(match, ids=iter(range(9001, 99999, 3))):
            i = next(ids)
            return (f"#{match.group(1)} = ( CONVERSION_BASED_UNIT('INCH',#{i}) LENGTH_UNIT() NAMED_UNIT(#{i + 1}) );\n"
                    f"#{i} = LENGTH_MEASURE_WITH_UNIT(LENGTH_MEASURE(25.4),#{i + 2});\n"
                    f"#{i + 1} = DIMENSIONAL_EXPONENTS(1.,0.,0.,0.,0.,0.,0.);\n"
                    f"#{i + 2} = ( LENGTH_UNIT() NAMED_UNIT(*) SI_UNIT(.MILLI.,.METRE.) );")

        text = re.sub(r"#(\d+) = \( LENGTH_UNIT\(\) NAMED_UNIT\(\*\) SI_UNIT\(\.MILLI\.,\.METRE\.\) \);", inch, text)
    path.write_text(text)


@pytest.mark.parametrize("inches", [False, True])
def test_one_step_assembly_maps_its_named_solids_to_parts_and_chambers(tmp_path, inches):
    """A body, a plate touching it and a chamber solid inside the body, all in one STEP file with
    named solids (in mm, or in inches in its header for a robot file in mm): `eelrom mesh --list-solids`
    lists them; parts and the chamber take them by name and index; the regions' volumes and the cavity
    are the solids' (boxes: exact) in the robot file's mm."""
    scale = 25.4 if inches else 1.0
    boxes = {"body": ((0, -5, -5), (40, 5, 5)), "plate": ((0, -5, -7), (40, 5, -5)),
             "chamber": ((10, -2, -2), (30, 2, 2)), "spare": ((60, 0, 0), (61, 1, 1))}
    boxes = {k: tuple(tuple(v / scale for v in corner) for corner in box) for k, box in boxes.items()}
    _step_assembly(tmp_path / "robot.step", boxes, inches)
    listed = run_cli("mesh", "--list-solids", str(tmp_path / "robot.step"))
    assert listed.returncode == 0, listed.stderr
    rows = [line.split() for line in listed.stdout.splitlines() if line.split() and line.split()[0].isdigit()]
    assert [r[1] for r in rows] == ["body", "plate", "chamber", "spare"]
    assert float(rows[0][2]) == pytest.approx(4000.0, rel=1e-6)  # mm^3 whatever the file's unit
    data = {"name": "assembly", "units": "mm",
            "parts": [{"file": "robot.step", "solids": ["body"], "region": "silicone", "material": SILICONE},
                      {"file": "robot.step", "solids": [1], "region": "layer", "material": SILICONE}],
            "chambers": [{"name": "c", "file": "robot.step", "solids": ["chamber"]}],
            "inputs": [{"chambers": ["c"]}], "fixed": {"plane": {"axis": "x", "side": "min"}},
            "outputs": {"centerline": {"n": 4, "axis": "x", "start": "min"}}, "mesh": {"size": 4.0}}
    (tmp_path / "robot.yaml").write_text(yaml.safe_dump(data))
    m = build_robot(tmp_path / "robot.yaml")
    vol = np.bincount(m.region, weights=tet_volumes(m.nodes, m.tets))
    assert vol == pytest.approx([4000.0 - 20 * 4 * 4, 40 * 10 * 2], rel=1e-9)
    assert cavity_volumes(m.nodes.ravel(), m.tris, m.tri_chamber.astype(int), 1) == pytest.approx([320.0], rel=1e-9)
    assert m.nodes[:, 0].max() == pytest.approx(40.0)  # the spare solid is left out
    for solids, phrase in ((["lid"], "no solid named 'lid'"), ([7], "has 4 solids (0..3), not 7")):
        data["parts"][1]["solids"] = solids
        (tmp_path / "robot.yaml").write_text(yaml.safe_dump(data))
        with pytest.raises(RobotFileError, match=re.escape(phrase)):
            build_robot(tmp_path / "robot.yaml")
    data["parts"][1]["solids"] = ["body"]
    (tmp_path / "robot.yaml").write_text(yaml.safe_dump(data))
    with pytest.raises(RobotFileError, match="take the same solid"):
        build_robot(tmp_path / "robot.yaml")


def test_cavities_the_parts_already_have_take_a_chamber_by_overlap_or_by_point(tmp_path):
    """A body with a chamber cavity and an inlet stub cut, as CAD exports a segment, and a chamber
    solid that lacks the stub and has filleted edges (smaller than the cavity, its faces nowhere on
    the cavity's): the chamber takes the cavity, the walls are the part's (a closed surface: its
    pressure load sums to zero, its volume is the cavity's to round-off), and the mesh summary says
    how far the solid and the cavity differ. A point inside the cavity selects it without a file."""
    from eelrom.fem.pressure import pressure_force
    from eelrom.stages.mesh_simulate import mesh_summary

    def body(occ):
        hole = occ.addBox(10, -2, -2, 20, 4, 4)
        stub = occ.addBox(12, -0.5, 2, 1, 1, 2)  # the inlet, closed inside the body
        cavity, _ = occ.fuse([(3, hole)], [(3, stub)])
        occ.cut([(3, occ.addBox(0, -5, -5, 40, 10, 10))], cavity)

    def chamber(occ):
        box = occ.addBox(10, -2, -2, 20, 4, 4)
        occ.synchronize()
        occ.fillet([box], [abs(e) for _, e in occ.getEntities(1)][:4], [0.5])

    from eelrom.mesh.examples import write_parts

    write_parts({"body": body, "chamber": chamber}, tmp_path)
    data = {"name": "segment", "units": "mm",
            "parts": [{"file": "body.step", "region": "silicone", "material": SILICONE}],
            "chambers": [{"name": "c", "file": "chamber.step"}],
            "inputs": [{"chambers": ["c"]}], "fixed": {"plane": {"axis": "x", "side": "min"}},
            "outputs": {"centerline": {"n": 4, "axis": "x", "start": "min"}}, "mesh": {"size": 3.0}}
    cavity = 20 * 4 * 4 + 1 * 1 * 2
    for chamber_entry in ({"name": "c", "file": "chamber.step"}, {"name": "c", "point": [20.0, 0.0, 0.0]}):
        data["chambers"] = [chamber_entry]
        (tmp_path / "robot.yaml").write_text(yaml.safe_dump(data))
        m = build_robot(tmp_path / "robot.yaml")
        vol = tet_volumes(m.nodes, m.tets).sum()
        assert vol == pytest.approx(4000 - cavity, rel=1e-9)
        assert cavity_volumes(m.nodes.ravel(), m.tris, m.tri_chamber.astype(int), 1) == pytest.approx([cavity], rel=1e-9)
        f = pressure_force(m.nodes.ravel(), m.tris, np.ones(len(m.tris)), m.n_dof).reshape(-1, 3).sum(0)
        wall_area = 2 * (20 * 4 + 20 * 4 + 4 * 4) + 4 * 1 * 2
        assert np.abs(f).max() < 1e-6 * wall_area  # a closed surface: the pressure's net force is zero
        fit = mesh_summary(m)["cavity_fit"]
        if "file" in chamber_entry:
            assert fit["c"]["volume_cavity"] == pytest.approx(cavity, rel=1e-9)
            assert 0 < cavity - fit["c"]["volume_solid"] < 3.0  # the stub's 2 and the fillets' few tenths
        else:
            assert fit == {}
    data["chambers"] = [{"name": "c", "point": [2.0, 0.0, 0.0]}]
    (tmp_path / "robot.yaml").write_text(yaml.safe_dump(data))
    with pytest.raises(RobotFileError, match="no cavity of the parts contains the point"):
        build_robot(tmp_path / "robot.yaml")


def test_a_poor_volume_mesh_is_remeshed_inside_its_own_boundary_and_simulates(tmp_path):
    """A block with a box cavity as an unoptimized tetrahedral mesh (slivers) and its cavity STL:
    as it is, its minimum shape quality is low; with volume_mesh.remesh it is meshed anew inside the
    same boundary faces (volume and cavity to round-off, quality above 0.3) and steps under pressure."""
    import gmsh
    import meshio

    from eelrom.fem.trials import build_simulator

    gmsh.initialize()
    gmsh.option.setNumber("General.Terminal", 0)
    occ = gmsh.model.occ
    occ.cut([(3, occ.addBox(0, -5, -5, 40, 10, 10))], [(3, occ.addBox(10, -2, -2, 20, 4, 4))])
    occ.synchronize()
    gmsh.option.setNumber("Mesh.MeshSizeMax", 3.0)
    gmsh.option.setNumber("Mesh.Optimize", 0)
    gmsh.model.mesh.generate(3)
    tags, xyz, _ = gmsh.model.mesh.getNodes()
    _, conn = gmsh.model.mesh.getElementsByType(4)
    gmsh.finalize()
    index = {t: i for i, t in enumerate(tags)}
    meshio.write(tmp_path / "poor.vtu", meshio.Mesh(xyz.reshape(-1, 3), [("tetra", np.vectorize(index.get)(conn.reshape(-1, 4)))]))
    _box((10, -2, -2), (30, 2, 2)).export(tmp_path / "cavity.stl")
    data = {"name": "block", "units": "mm", "volume_mesh": {"file": "poor.vtu", "regions": {"all": SILICONE}},
            "chambers": [{"name": "c", "file": "cavity.stl"}], "inputs": [{"chambers": ["c"]}],
            "fixed": {"plane": {"axis": "x", "side": "min"}},
            "outputs": {"centerline": {"n": 4, "axis": "x", "start": "min"}}, "mesh": {"size": 3.0}}
    meshes = {}
    for remesh in (False, True):
        data["volume_mesh"]["remesh"] = remesh
        (tmp_path / "robot.yaml").write_text(yaml.safe_dump(data))
        meshes[remesh] = m = build_robot(tmp_path / "robot.yaml")
        assert tet_volumes(m.nodes, m.tets).sum() == pytest.approx(4000 - 320, rel=1e-9)
        assert cavity_volumes(m.nodes.ravel(), m.tris, m.tri_chamber.astype(int), 1) == pytest.approx([320.0], rel=1e-9)
    assert meshes[False].quality.min() < 0.1 < 0.3 < meshes[True].quality.min()
    sim = build_simulator(meshes[True])
    for _ in range(5):
        sim.step(np.array([10.0]))
    moved = sim.state.x - meshes[True].nodes.ravel()
    assert np.isfinite(moved).all() and np.abs(moved).max() > 1e-3
    data["volume_mesh"]["regions"] = {"all": SILICONE, "other": SILICONE}
    (tmp_path / "robot.yaml").write_text(yaml.safe_dump(data))
    with pytest.raises((RobotFileError, ConfigError)):
        build_robot(tmp_path / "robot.yaml")
