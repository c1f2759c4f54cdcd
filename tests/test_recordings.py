"""Trials recorded elsewhere: the readers' checks, and a round trip store -> NPZ / CSV -> eelrom import
that trains the same ROMs."""

from __future__ import annotations

import shutil
import subprocess
import sys

import numpy as np
import pytest
import yaml

from conftest import run_cli
from eelrom.errors import RecordingError
from eelrom.recordings import read_recording, write_recording

TRAIN = {"lopinf": {"r": [2, 4], "trial_sets": [[1], [1, 2]]}, "dmdc": {"r": [2, 4], "trial_sets": [[1]]},
         "era": {"r": [2, 4], "trial_sets": [[1], [1, 2]]}}
ORIGINAL = {1: 40, 2: 17}  # recorded trial n is the exported trial ORIGINAL[n]


def recorded_plan(tmp_path, files, train, csv=False):
    entries = [{"file": str(f), **({"inputs": [f"u{i}" for i in range(6)],
                                    "outputs": [f"y{i}" for i in range(40)]} if csv else {})} for f in files]
    plan = {"name": "rig", "simulate": {"recorded": entries}, "train": train}
    path = tmp_path / ("rig-csv.yaml" if csv else "rig.yaml")
    path.write_text(yaml.safe_dump(plan))
    return path


def roms_by_identity(plan, store, numbering):
    from eelrom import stages

    out = {}
    for job in stages.train_jobs(plan)[1]:
        art = store.open(job.ref)
        trials = tuple(numbering.get(t, t) for t in job.config["trials"])
        out[(job.config["method"], job.config["r"], trials)] = stages.load_rom(art)
    return out


def test_exported_trials_import_back_and_train_the_same_roms(trained, tmp_path):
    from eelrom.config import load_plan
    from eelrom.store import ArtifactStore

    plan, store = trained
    root = tmp_path / "store"
    shutil.copytree(store.root, root)
    files = {}
    for fmt in ("npz", "csv", "h5"):
        for t in (40, 17):
            path = tmp_path / f"trial{t}.{fmt}"
            r = run_cli("export", str(path), "-c", str(plan_path()), *sets(), "--store", str(root), "--trial", str(t))
            assert r.returncode == 0, r.stderr
            files.setdefault(fmt, []).append(path)
    original = roms_by_identity(plan, ArtifactStore(root), {})
    for fmt, train, csv in (("npz", TRAIN, False), ("h5", TRAIN, False),
                            ("csv", {"lopinf": {"r": []}, "dmdc": {"r": []}, "era": TRAIN["era"]}, True)):
        (tmp_path / fmt).mkdir()
        yml = recorded_plan(tmp_path / fmt, files[fmt], train, csv)
        for cmd in ("import", "train", "estimate"):
            r = run_cli(cmd, "-c", str(yml), "--store", str(root))
            assert r.returncode == 0, (fmt, cmd, r.stdout + r.stderr)
        imported = roms_by_identity(load_plan(yml), ArtifactStore(root), ORIGINAL)
        assert imported and set(imported) <= set(original)
        for ident, rom in imported.items():
            ref = original[ident]
            for name in "ABCD":
                a, b = getattr(rom, name), getattr(ref, name)
                assert np.abs(a - b).max() <= 1e-10 * max(np.abs(b).max(), 1.0), (fmt, ident, name)


def plan_path():
    from conftest import ROOT

    return ROOT / "pipelines" / "tiny.yaml"


def sets():
    from conftest import TRAIN_SETS

    return [a for s in TRAIN_SETS for a in ("--set", s)]


def test_output_only_recordings_refuse_lopinf_in_one_sentence(tmp_path):
    path = write_recording(tmp_path / "run.csv", np.zeros((2, 50)), np.random.default_rng(0).standard_normal((4, 50)),
                           0.01)
    plan = {"name": "rig", "simulate": {"recorded": [{"file": str(path), "inputs": ["u0", "u1"],
                                                      "outputs": ["y0", "y1", "y2", "y3"]}]},
            "train": {"lopinf": {"r": [2], "trial_sets": [[1]]}, "dmdc": {"r": []}, "era": {"r": []}}}
    (tmp_path / "p.yaml").write_text(yaml.safe_dump(plan))
    r = run_cli("train", "-c", str(tmp_path / "p.yaml"), "--store", str(tmp_path / "s"))
    assert r.returncode != 0 and "lopinf needs the trials' states" in r.stderr and r.stderr.count("\n") <= 3


@pytest.mark.parametrize("arrays, fragment", [
    ({"inputs": np.zeros((2, 10)), "outputs": np.zeros((3, 9)), "dt": 0.01}, "inputs has 10 samples, the time axis 9"),
    ({"inputs": np.zeros((2, 10)), "outputs": np.full((3, 10), np.nan), "dt": 0.01}, "NaN or infinite"),
    ({"inputs": np.zeros((2, 10)), "outputs": np.zeros((3, 10)), "dt": 0.02}, "the plan's dt is 0.01"),
    ({"inputs": np.zeros((2, 10)), "outputs": np.zeros((3, 10))}, "neither 'dt' nor 'time'"),
    ({"outputs": np.zeros((3, 10)), "dt": 0.01}, "no array 'inputs'"),
    ({"inputs": np.zeros((2, 4)), "outputs": np.zeros((3, 4)), "time": np.array([0, 0.01, 0.03, 0.02])},
     "time must increase"),
])
def test_bad_recordings_are_refused_in_one_sentence(tmp_path, arrays, fragment):
    path = tmp_path / "bad.npz"
    np.savez(path, **arrays)
    with pytest.raises(RecordingError, match=fragment):
        read_recording(path, 0.01)


def test_nonuniform_time_is_resampled_when_asked(tmp_path):
    t = np.array([0.0, 0.01, 0.025, 0.03, 0.04])
    path = tmp_path / "run.npz"
    np.savez(path, inputs=np.zeros((1, 5)), outputs=2.0 * t[None, :], time=t)
    with pytest.raises(RecordingError, match="nonuniform: resample"):
        read_recording(path, 0.01)
    d = read_recording(path, 0.01, nonuniform="resample")
    assert np.allclose(d["time"], [0, 0.01, 0.02, 0.03, 0.04]) and np.allclose(d["outputs"], 2.0 * d["time"])


def test_import_of_a_bad_file_writes_nothing_and_exits_2(tmp_path):
    path = tmp_path / "bad.npz"
    np.savez(path, inputs=np.zeros((2, 10)), outputs=np.full((3, 10), np.nan), dt=0.01)
    (tmp_path / "p.yaml").write_text(yaml.safe_dump({"name": "rig", "simulate": {"recorded": [{"file": "bad.npz"}]}}))
    r = run_cli("import", "-c", str(tmp_path / "p.yaml"), "--store", str(tmp_path / "s"))
    assert r.returncode == 2 and "NaN or infinite" in r.stderr
    assert not list((tmp_path / "s").glob("simulate/*"))


@pytest.mark.parametrize("case", ["outputs", "column"])
def test_import_refuses_a_plan_with_one_bad_file_naming_it_and_writes_nothing(tmp_path, case):
    rng = np.random.default_rng(1)
    ext = ".npz" if case == "outputs" else ".csv"
    files = [write_recording(tmp_path / f"t{i}{ext}", rng.standard_normal((2, 30)), rng.standard_normal((4, 30)), 0.01)
             for i in range(2)]
    odd = tmp_path / f"t2{ext}"
    if case == "outputs":  # two outputs where the others have four
        write_recording(odd, rng.standard_normal((2, 30)), rng.standard_normal((2, 30)), 0.01)
    else:  # a column the plan names is missing
        text = files[0].read_text().splitlines()
        header = text[0].split(",")
        keep = [i for i, h in enumerate(header) if h != "y3"]
        odd.write_text("\n".join(",".join(row.split(",")[i] for i in keep) for row in text) + "\n")
    entries = [{"file": str(f), **({"inputs": ["u0", "u1"], "outputs": ["y0", "y1", "y2", "y3"]}
                                   if case == "column" else {})} for f in [*files, odd]]
    (tmp_path / "p.yaml").write_text(yaml.safe_dump({"name": "rig", "simulate": {"recorded": entries}}))
    r = run_cli("import", "-c", str(tmp_path / "p.yaml"), "--store", str(tmp_path / "s"))
    assert r.returncode == 2 and f"t2{ext}" in r.stderr, r.stderr
    assert ("2 outputs" in r.stderr) if case == "outputs" else ("y3" in r.stderr)
    assert not list((tmp_path / "s").glob("simulate/*"))


def test_a_trial_exports_as_an_xdmf_time_series_of_the_deforming_mesh(trained, tmp_path):
    import meshio

    from eelrom import stages

    plan, store = trained
    path = tmp_path / "trial40.xdmf"
    r = run_cli("export", str(path), "-c", str(plan_path()), *sets(), "--store", str(store.root), "--trial", "40")
    assert r.returncode == 0, r.stderr
    art = store.open(stages.trial_job(plan, 40).ref)
    mesh = stages.load_mesh(store.open(stages.mesh_jobs(plan)[0].ref))
    states, inputs = art.load("states"), art.load("inputs")
    with meshio.xdmf.TimeSeriesReader(path) as reader:
        points, cells = reader.read_points_cells()
        assert reader.num_steps == states.shape[1]
        t, point_data, cell_data = reader.read_data(states.shape[1] - 1)
    assert {c.type for c in cells} == {"tetra", "triangle"} and len(points) == len(mesh.nodes)
    last = states[:, -1].reshape(-1, 3)
    assert np.allclose(point_data["displacement"], last - mesh.nodes)
    tri_p = (mesh.chamber_inputs @ inputs[:, -1])[mesh.tri_chamber.astype(int)]
    assert np.allclose(cell_data["pressure"][1], tri_p) and t == pytest.approx(0.01 * (states.shape[1] - 1))
    _read_with_vtk(path, mesh, states)
    # a second export to the same name rewrites its own pair; no export writes over a file it was not named
    again = run_cli("export", str(path), "-c", str(plan_path()), *sets(), "--store", str(store.root), "--trial", "40")
    assert again.returncode == 0, again.stderr
    recording = tmp_path / "t40.h5"
    assert run_cli("export", str(recording), "-c", str(plan_path()), *sets(), "--store", str(store.root),
                   "--trial", "40").returncode == 0
    size = recording.stat().st_size
    r = run_cli("export", str(tmp_path / "t40.xdmf"), "-c", str(plan_path()), *sets(), "--store", str(store.root),
                "--trial", "40")
    assert r.returncode == 1 and "t40.h5, which exists" in r.stderr and recording.stat().st_size == size
    assert not (tmp_path / "t40.xdmf").exists()
    r = run_cli("export", str(tmp_path / "trial40.h5"), "-c", str(plan_path()), *sets(), "--store",
                str(store.root), "--trial", "40")
    assert r.returncode == 1 and "would break that XDMF" in r.stderr


def _read_with_vtk(path, mesh, states):
    """ParaView's reader (VTK's vtkXdmfReader, in its own process: a file it cannot parse may crash
    it) reads every step: the points, the cells and the last step's displacement."""
    script = f"""
import sys
import numpy as np
from vtkmodules.vtkIOXdmf2 import vtkXdmfReader
from vtkmodules.util.numpy_support import vtk_to_numpy
r = vtkXdmfReader()
r.SetFileName({str(path)!r})
r.UpdateInformation()
steps = r.GetOutputInformation(0).Get(r.GetExecutive().TIME_STEPS())
r.UpdateTimeStep(steps[-1])
grid = r.GetOutputDataObject(0).GetBlock(0)  # the time series (block 1: meshio's static mesh it includes)
np.savez(sys.argv[1], steps=np.asarray(steps), points=vtk_to_numpy(grid.GetPoints().GetData()),
         cell_types=np.array([grid.GetCellType(i) for i in range(grid.GetNumberOfCells())]),
         displacement=vtk_to_numpy(grid.GetPointData().GetArray("displacement")))
"""
    out = path.with_name("vtk.npz")
    r = subprocess.run([sys.executable, "-c", script, str(out)], capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr
    got = np.load(out)
    assert len(got["steps"]) == states.shape[1] and np.allclose(got["points"], mesh.nodes)
    vtk_tetra, vtk_triangle = 10, 5
    assert np.sum(got["cell_types"] == vtk_tetra) == len(mesh.tets)
    assert np.sum(got["cell_types"] == vtk_triangle) == len(mesh.tris)
    assert np.allclose(got["displacement"], states[:, -1].reshape(-1, 3) - mesh.nodes)


def test_a_recorded_dataset_runs_end_to_end_and_era_recovers_its_system(tmp_path):
    """Output-only recordings of a known 2-state, 2-input system (outputs offset by 1 mm at rest):
    `eelrom run` imports, trains, estimates and reports, and ERA r = 2 predicts held-out trials
    to round-off."""
    from eelrom import stages
    from eelrom.config import load_plan
    from eelrom.store import ArtifactStore

    rng = np.random.default_rng(0)
    a, b, c = np.diag([0.95, 0.9]), rng.standard_normal((2, 2)), rng.standard_normal((4, 2))
    for i in range(3):
        u, x = rng.standard_normal((2, 300)), np.zeros((2, 300))
        for k in range(299):
            x[:, k + 1] = a @ x[:, k] + b @ u[:, k]
        write_recording(tmp_path / f"run{i}.csv", u, c @ x + 1.0, 0.01)
    entries = [{"file": f"run{i}.csv", "inputs": ["u0", "u1"], "outputs": ["y0", "y1", "y2", "y3"]} for i in range(3)]
    plan = {"name": "rig", "simulate": {"recorded": entries},
            "train": {"lopinf": {"r": []}, "dmdc": {"r": []}, "era": {"r": [2], "trial_sets": [[1]]}}}
    (tmp_path / "rig.yaml").write_text(yaml.safe_dump(plan))
    r = run_cli("run", str(tmp_path / "rig.yaml"), "--store", str(tmp_path / "s"), cwd=tmp_path)
    assert r.returncode == 0, r.stdout + r.stderr
    assert (tmp_path / "report" / "index.html").is_file()
    rows = stages.estimation_rows(load_plan(tmp_path / "rig.yaml"), ArtifactStore(tmp_path / "s"))
    assert {row["test_trial"] for row in rows} == {2, 3}
    assert max(row["e_y"] for row in rows if row["law"] == "open") < 1e-6
