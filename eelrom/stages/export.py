"""``eelrom export``: a trial or a closed-loop run out of the store, in the formats ``eelrom import`` reads,
and a trial's deforming mesh as an XDMF time series for ParaView."""

from __future__ import annotations

import contextlib
from pathlib import Path

import numpy as np

from ..config import Plan
from ..errors import EelromError
from ..store import ArtifactStore
from .jobs import Job, mesh_jobs
from .mesh_simulate import load_mesh


def refuse_to_overwrite_a_companion(path: Path) -> None:
    """An XDMF's arrays go to the ``.h5`` beside it: never write over a file the user did not name.

    Refuses an ``.xdmf`` whose ``.h5`` exists without that ``.xdmf`` (someone's recording), and an
    ``.h5`` that an ``.xdmf`` beside it keeps its arrays in (writing it would break that XDMF).
    """
    path = Path(path)
    h5, xdmf = path.with_suffix(".h5"), path.with_suffix(".xdmf")
    if path.suffix.lower() == ".xdmf" and h5.exists() and not path.exists():
        raise EelromError(f"{path.name} keeps its arrays in {h5.name}, which exists and is not that XDMF's: "
                          f"name another file, or move {h5.name}")
    if path.suffix.lower() in (".h5", ".hdf5") and xdmf.exists() and path.name in xdmf.read_text(errors="replace"):
        raise EelromError(f"{xdmf.name} keeps its arrays in {path.name}: writing it would break that XDMF; "
                          "name another file")


def export_trial(store: ArtifactStore, job: Job, path: Path) -> Path:
    """Write a trial artifact as NPZ, HDF5 or CSV (states kept except in CSV), or its mesh as XDMF.

    The arrays are as recorded (not centered), so the file imports back to the same centered data.

    Returns
    -------
    Path
    """
    refuse_to_overwrite_a_companion(path)
    art = store.open(job.ref)
    t = art.load("time")
    dt = float(t[1] - t[0])
    if Path(path).suffix.lower() == ".xdmf":
        if "states" not in art or "mesh" not in job.upstream:
            raise EelromError(f"trial {art.attrs['trial']} has no FEM states to write as a mesh (a recording "
                              "without states); export it as .npz, .h5 or .csv")
        mesh = load_mesh(store.open(job.upstream["mesh"]))
        return write_xdmf(Path(path), mesh, art.load("states"), art.load("inputs"), dt)
    states = art.load("states") if "states" in art else None
    return _write(path, art.load("inputs"), art.load("outputs"), dt, states)


def export_run(store: ArtifactStore, job: Job, path: Path) -> Path:
    """Write a closed-loop run as a recording: inputs u_0..u_{K-1}, the outputs measured with them
    (y_0..y_{K-1}) and the reference they tracked (``reference`` in NPZ and HDF5, columns ``r0..`` in
    CSV), outputs and reference as measured (the dataset's neutral output added back).

    Returns
    -------
    Path
    """
    if Path(path).suffix.lower() == ".xdmf":
        raise EelromError("a closed-loop run records the outputs, not the FEM states; export a trial as .xdmf")
    refuse_to_overwrite_a_companion(path)
    art = store.open(job.ref)
    if "inputs" not in art:
        raise EelromError(f"control run {job.ref.key} has no loop ({art.attrs.get('controller_error', 'no controller')})")
    data = store.open(job.upstream["dataset"])
    dt = float(data.load("time")[1] - data.load("time")[0])
    rest = data.load("neutral_output")[:, None]
    u = art.load("inputs")
    k = u.shape[1]
    y = art.load("outputs")[:, :k] + rest
    return _write(path, u, y, dt, None, reference=art.load("reference")[:, :k] + rest)


def export_controller_rom(store: ArtifactStore, job: Job, path: Path) -> Path:
    """Write the ROM a control run's controller predicts with (stabilized where its fit was not), in
    :meth:`LinearROM.save`'s layout plus ``neutral_output`` (p,): the neutral output the controller
    subtracts from every measurement.

    Returns
    -------
    Path
    """
    from .control_runs import deployed_controller

    if Path(path).suffix.lower() != ".npz":
        raise EelromError(f"a ROM is written as .npz, not '{Path(path).suffix}'")
    controller = deployed_controller(store, job)
    try:
        return controller.rom.save(path, neutral_output=controller.neutral_output)
    except OSError as exc:
        raise EelromError(f"cannot write {path}: {exc.strerror or exc}") from None


def _write(path, u, y, dt, states, reference=None) -> Path:
    from ..recordings import write_recording

    try:
        return write_recording(path, u, y, dt, states, reference=reference)
    except OSError as exc:
        raise EelromError(f"cannot write {path}: {exc.strerror or exc}") from None


def write_xdmf(path: Path, mesh, states: np.ndarray, inputs: np.ndarray, dt: float) -> Path:
    """The deforming mesh as an XDMF time series (ParaView: *Warp By Vector* on ``displacement``).

    Point data ``displacement`` (mm) on the nodes; cell data ``pressure`` (kPa) on the chamber
    walls and ``region`` on the tetrahedra. Only cells VTK's ``vtkXdmfReader`` reads are written
    (tetrahedra and triangles: meshio writes vertex cells without the node count VTK expects).

    Returns
    -------
    Path
        The ``.xdmf`` file (its arrays in the ``.h5`` beside it).
    """
    import meshio

    cells = [("tetra", mesh.tets), ("triangle", mesh.tris)]
    chamber_pressure = mesh.chamber_inputs @ inputs  # (C, K)
    tri_chamber = mesh.tri_chamber.astype(int)
    region = [mesh.region.astype(float), np.full(len(mesh.tris), -1.0)]
    path = Path(path).resolve()
    try:  # meshio writes the .h5 beside the working directory's name for it: write from the file's directory
        with contextlib.chdir(path.parent), meshio.xdmf.TimeSeriesWriter(path.name) as w:
            w.write_points_cells(mesh.nodes, cells)
            for k in range(states.shape[1]):
                disp = states[:, k].reshape(-1, 3) - mesh.nodes
                w.write_data(k * dt, point_data={"displacement": disp},
                             cell_data={"pressure": [np.zeros(len(mesh.tets)), chamber_pressure[tri_chamber, k]],
                                        "region": region})
    except OSError as exc:
        raise EelromError(f"cannot write {path}: {exc.strerror or exc}") from None
    return path


def export_mesh(plan: Plan, store: ArtifactStore, path: Path) -> None:
    """Write the plan's mesh to ``path`` in any format meshio writes (by its suffix): the tetrahedra
    with their ``region`` and the chamber wall triangles with their ``chamber`` (-1 elsewhere)."""
    import meshio

    art = store.open(mesh_jobs(plan)[0].ref)
    tets, tris = art.load("tets"), art.load("tris")
    m = meshio.Mesh(art.load("nodes"), [("tetra", tets), ("triangle", tris)],
                    cell_data={"region": [art.load("region").astype(np.int32), np.full(len(tris), -1, np.int32)],
                               "chamber": [np.full(len(tets), -1, np.int32), art.load("tri_chamber").astype(np.int32)]})
    try:
        m.write(path)
    except Exception as exc:  # meshio raises several types for unknown formats
        raise EelromError(f"cannot export the mesh to {path}: {exc}") from None
