"""A robot from a ready volume mesh (meshio) and one closed surface per chamber (a SOFA scene's files).

The chamber walls are the mesh's own boundary faces that lie on the chamber's surface (every
vertex and the centroid within a tolerance of it). SOFA's ``SurfacePressureConstraint``
instead maps the STL's triangles barycentrically into the volume; eelrom puts the load on
mesh faces because then the cavity the load acts on is exactly the one the elements bound:
the walls are checked to be closed, their volume is the chamber's, and the pressure
stiffness of a closed cavity is symmetric. A surface that does not follow the mesh's
cavity is an error, not a silently misplaced load.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..errors import RobotFileError
from .robot_file import RobotFile
from ..fem.robot_mesh import boundary_faces
from .surfaces import read_closed_surface


def read_volume_mesh(robot: RobotFile, base: Path):
    """The tetrahedra and regions of ``robot.volume_mesh``, in file units.

    Returns
    -------
    nodes : (N, 3) float
    tets : (E, 4) int
    region : (E,) int
    region_names : list of str
    """
    import meshio

    spec = robot.volume_mesh
    path = base / spec.file
    try:
        mesh = meshio.read(str(path))
    except Exception as exc:
        raise RobotFileError(f"volume mesh {path} could not be read: {str(exc).splitlines()[0] if str(exc) else exc}") from None
    blocks = [i for i, b in enumerate(mesh.cells) if b.type == "tetra"]
    if not blocks:
        raise RobotFileError(f"volume mesh {path} holds no linear tetrahedra (cell types: "
                             f"{', '.join(sorted({b.type for b in mesh.cells})) or 'none'})")
    tets = np.concatenate([mesh.cells[i].data for i in blocks]).astype(np.int64)
    groups = _cell_groups(mesh, blocks)
    names = list(spec.regions)
    region = np.full(len(tets), -1)
    if names == ["all"]:
        region[:] = 0
    else:
        unknown = [n for n in names if n not in groups]
        if unknown:
            raise RobotFileError(f"volume mesh {path} has no cell group {unknown[0]} (groups: "
                                 f"{', '.join(sorted(groups)) or 'none; use the region name all'})")
        for i, n in enumerate(names):
            region[groups[n]] = i
        if (region < 0).any():
            raise RobotFileError(f"volume mesh {path}: {(region < 0).sum()} tetrahedra are in none of the regions "
                                 f"{', '.join(names)}")
    used = np.unique(tets)
    remap = np.full(len(mesh.points), -1, np.int64)
    remap[used] = np.arange(len(used))
    return np.asarray(mesh.points, float)[used, :3], remap[tets], region, names


def _cell_groups(mesh, blocks: list[int]) -> dict[str, np.ndarray]:
    """Element indices (into the concatenated tetra blocks) of each named cell group."""
    offsets = np.cumsum([0] + [len(mesh.cells[i].data) for i in blocks])
    out: dict[str, list] = {}
    for name, per_block in (mesh.cell_sets or {}).items():
        for k, i in enumerate(blocks):
            if i < len(per_block) and per_block[i] is not None and len(per_block[i]):
                out.setdefault(name, []).append(offsets[k] + np.asarray(per_block[i], int))
    physical = mesh.cell_data.get("gmsh:physical")
    if physical is not None:
        tag_names = {int(v[0]): n for n, v in mesh.field_data.items() if len(v) > 1 and int(v[1]) == 3}
        for k, i in enumerate(blocks):
            tags = np.asarray(physical[i])
            for tag in np.unique(tags):
                name = tag_names.get(int(tag), str(int(tag)))
                out.setdefault(name, []).append(offsets[k] + np.flatnonzero(tags == tag))
    return {n: np.unique(np.concatenate(v)) for n, v in out.items()}


def locate_walls(robot: RobotFile, base: Path, nodes: np.ndarray, tets: np.ndarray):
    """The boundary faces of the mesh on each chamber's surface (file units).

    Returns
    -------
    tris : (T, 3) int
    tri_chamber : (T,) int
    """
    import trimesh

    faces, opposite = boundary_faces(tets)
    # each face's normal toward the element it bounds: out of a cavity
    a, b, c = (nodes[faces[:, i]] for i in range(3))
    flip = np.einsum("ij,ij->i", np.cross(b - a, c - a), nodes[opposite] - a) < 0
    faces[flip] = faces[flip][:, [0, 2, 1]]
    edge = np.linalg.norm(nodes[faces[:, 0]] - nodes[faces[:, 1]], axis=1)
    tol = max(robot.mesh.tolerance, 0.05 * float(np.median(edge)))
    tris, owner = [], []
    taken = np.zeros(len(faces), bool)
    for c, chamber in enumerate(robot.chambers):
        path = base / chamber.file
        if path.suffix.lower() not in (".stl", ".obj", ".ply", ".off"):
            raise RobotFileError(f"chamber {chamber.name}: with a volume mesh a chamber is a closed surface "
                                 f"(STL, OBJ, PLY, OFF), not {path.name}")
        surf = read_closed_surface(path, f"chamber {chamber.name}")
        lo, hi = surf.bounds[0] - tol, surf.bounds[1] + tol
        cand = np.flatnonzero(~taken & np.all((nodes[faces].min(1) >= lo) & (nodes[faces].max(1) <= hi), axis=1))
        if len(cand):
            # the vertices: a mesh face's centroid is off a curved surface by the face's own sagitta
            _, dist, _ = trimesh.proximity.closest_point(surf, nodes[faces[cand]].reshape(-1, 3))
            cand = cand[dist.reshape(-1, 3).max(1) <= tol]
        if not len(cand):
            raise RobotFileError(f"chamber {chamber.name} ({chamber.file}) is not a cavity of the volume mesh: "
                                 f"no boundary face lies on it within {tol:.3g} {robot.units}")
        _check_closed(faces[cand], chamber.name, nodes)
        taken[cand] = True
        tris.append(faces[cand])
        owner.append(np.full(len(cand), c))
        volume = abs(_enclosed_volume(nodes, faces[cand]))
        if abs(volume - surf.volume) > 0.05 * surf.volume:  # coarse faces cut a curved cavity's corners
            raise RobotFileError(f"chamber {chamber.name}: the mesh's cavity holds {volume:.4g} but the surface "
                                 f"{surf.volume:.4g} cubic {robot.units}; the surface does not follow the cavity")
    return np.concatenate(tris), np.concatenate(owner)


def _check_closed(tris: np.ndarray, name: str, nodes: np.ndarray) -> None:
    edges = np.sort(np.concatenate([tris[:, [0, 1]], tris[:, [1, 2]], tris[:, [2, 0]]]), axis=1)
    uniq, counts = np.unique(edges, axis=0, return_counts=True)
    if (counts != 2).any():
        e = uniq[counts != 2][0]
        p = nodes[e].mean(0)
        raise RobotFileError(f"chamber {name}: the mesh faces on its surface do not close ({int((counts != 2).sum())} "
                             f"open edges, e.g. near ({p[0]:.4g}, {p[1]:.4g}, {p[2]:.4g})); the cavity may be open "
                             "to the outside or the surface may not follow it")


def _enclosed_volume(nodes: np.ndarray, tris: np.ndarray) -> float:
    p = nodes[tris]
    return float(np.einsum("ij,ij->i", p[:, 0], np.cross(p[:, 1], p[:, 2])).sum() / 6.0)


def remesh_volume(nodes: np.ndarray, tets: np.ndarray, size: float, optimize: bool = True) -> tuple[np.ndarray, np.ndarray]:
    """New tetrahedra of ``size`` (gmsh, Netgen-optimized where ``optimize``) filling the volume the
    boundary faces of ``tets`` enclose: the outer shell and each cavity's, their triangles kept.

    Returns
    -------
    nodes : (N', 3) float
    tets : (E', 4) int

    Raises
    ------
    RobotFileError
        When gmsh cannot mesh the enclosed volume.
    """
    import scipy.sparse as sp
    from scipy.sparse.csgraph import connected_components

    from .gmsh_mesh import gmsh_model

    faces = boundary_faces(tets)[0]
    incidence = sp.csr_matrix((np.ones(faces.size), (np.repeat(np.arange(len(faces)), 3), faces.ravel())),
                              shape=(len(faces), len(nodes)))
    n_shells, shell = connected_components(incidence @ incidence.T, directed=False)
    with gmsh_model("remesh") as gmsh:
        surfaces, extent = [], []
        for c in range(n_shells):
            f = faces[shell == c]
            used = np.unique(f)
            s = gmsh.model.addDiscreteEntity(2)
            gmsh.model.mesh.addNodes(2, s, (used + 1).tolist(), nodes[used].ravel().tolist())
            gmsh.model.mesh.addElementsByType(s, 2, [], (f + 1).ravel().tolist())
            surfaces.append(s)
            extent.append(np.ptp(nodes[used], axis=0).prod())
        outer_first = np.argsort(extent)[::-1]  # the outer shell encloses the cavities' boxes
        gmsh.model.geo.addVolume([gmsh.model.geo.addSurfaceLoop([surfaces[i]]) for i in outer_first])
        gmsh.model.geo.synchronize()
        gmsh.option.setNumber("Mesh.MeshSizeMax", size)
        gmsh.option.setNumber("Mesh.Optimize", int(optimize))
        gmsh.option.setNumber("Mesh.OptimizeNetgen", int(optimize))
        try:
            gmsh.model.mesh.generate(3)
        except Exception as exc:
            raise RobotFileError(f"gmsh could not remesh the volume mesh inside its boundary: "
                                 f"{str(exc).splitlines()[0]}") from None
        tags, xyz, _ = gmsh.model.mesh.getNodes()
        _, conn = gmsh.model.mesh.getElementsByType(4)
    index = np.zeros(int(tags.max()) + 1, np.int64)
    index[tags.astype(np.int64)] = np.arange(len(tags))
    return xyz.reshape(-1, 3), index[conn.astype(np.int64)].reshape(-1, 4)
