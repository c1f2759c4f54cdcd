"""What every gmsh-built robot shares: a model, the size field, and reading the mesh back."""

from __future__ import annotations

import os
import sys
from contextlib import contextmanager

import numpy as np


@contextmanager
def gmsh_model(name: str, verbose: bool = False):
    """An empty gmsh model; gmsh is initialized before and finalized after unless it already runs."""
    import gmsh

    owns = not gmsh.isInitialized()
    if owns:
        gmsh.initialize(interruptible=False)
    try:
        gmsh.option.setNumber("General.Terminal", 1 if verbose else 0)
        gmsh.option.setNumber("General.NumThreads", 1)
        gmsh.model.add(name)
        yield gmsh
    finally:
        if gmsh.isInitialized() and gmsh.model.list():
            gmsh.model.remove()
        if owns:
            gmsh.finalize()


def set_sizes(gmsh, wall_surfaces: list[int], size: float, size_chamber: float, refine_distance: float,
              optimize: bool) -> None:
    """Elements of ``size_chamber`` on the walls growing to ``size`` over ``refine_distance``; spline
    faces meshed by MeshAdapt."""
    fd = gmsh.model.mesh.field
    f_dist = fd.add("Distance")
    fd.setNumbers(f_dist, "SurfacesList", list(wall_surfaces))
    f_thr = fd.add("Threshold")
    fd.setNumber(f_thr, "InField", f_dist)
    fd.setNumber(f_thr, "SizeMin", min(size_chamber, size))
    fd.setNumber(f_thr, "SizeMax", size)
    fd.setNumber(f_thr, "DistMin", 0.0)
    fd.setNumber(f_thr, "DistMax", max(refine_distance, 1e-9))
    fd.setAsBackgroundMesh(f_thr)
    gmsh.option.setNumber("Mesh.MeshSizeFromPoints", 0)
    gmsh.option.setNumber("Mesh.MeshSizeFromCurvature", 0)
    gmsh.option.setNumber("Mesh.MeshSizeExtendFromBoundary", 0)
    gmsh.option.setNumber("Mesh.MeshSizeMax", size)
    gmsh.option.setNumber("Mesh.Optimize", 1 if optimize else 0)
    # gmsh's default surface algorithm can leave a flat spline face (a lofted taper) without
    # interior nodes: its triangles then span the face and the tetrahedra on them are needles.
    # MeshAdapt follows the size field on such faces.
    for _, s in gmsh.model.getEntities(2):
        if gmsh.model.getType(2, s) == "BSpline surface":
            gmsh.model.mesh.setAlgorithm(2, s, 1)


def read_mesh(gmsh, vol_region: dict[int, int], surf_chamber: dict[int, int]):
    """The generated linear tetrahedra of the volumes in ``vol_region`` and the triangles of the
    surfaces in ``surf_chamber``, on a compact node numbering.

    Returns
    -------
    nodes : (N, 3) float
    tets : (E, 4) int
    region : (E,) int
        ``vol_region`` of each element's volume.
    tris : (T, 3) int
    tri_chamber : (T,) int
    quality : (E,) float
        minSICN of each element.
    """
    node_tags, coords, _ = gmsh.model.mesh.getNodes()
    coords = coords.reshape(-1, 3)
    tets, region, tet_tags = [], [], []
    for vol, reg in vol_region.items():
        for et, tg, nd in zip(*gmsh.model.mesh.getElements(3, vol)):
            if et == 4:
                tets.append(nd.reshape(-1, 4))
                region.append(np.full(len(tg), reg))
                tet_tags.append(tg)
    tris, tri_ch = [], []
    for surf, c in surf_chamber.items():
        for et, _, nd in zip(*gmsh.model.mesh.getElements(2, surf)):
            if et == 2:
                tris.append(nd.reshape(-1, 3))
                tri_ch.append(np.full(len(nd) // 3, c))
    quality = np.asarray(gmsh.model.mesh.getElementQualities(np.concatenate(tet_tags), "minSICN"))
    tets = np.concatenate(tets)
    tris = np.concatenate(tris) if tris else np.zeros((0, 3), np.int64)
    used = np.unique(tets)
    row_of_tag = np.empty(int(node_tags.max()) + 1, np.int64)
    row_of_tag[node_tags.astype(np.int64)] = np.arange(len(node_tags))
    new_of_tag = np.full(int(node_tags.max()) + 1, -1, np.int64)
    new_of_tag[used] = np.arange(len(used))
    return (coords[row_of_tag[used]], new_of_tag[tets], np.concatenate(region), new_of_tag[tris],
            np.concatenate(tri_ch) if tri_ch else np.zeros(0, np.int64), quality)


def tet_quality(nodes: np.ndarray, tets: np.ndarray) -> np.ndarray:
    """gmsh's minSICN of linear tetrahedra given as arrays (an imported volume mesh), the measure
    the mesher's own elements carry: 1 for a regular tetrahedron, near 0 for a sliver, negative
    for an inverted one.

    Returns
    -------
    (E,) float

    Examples
    --------
    >>> regular = np.array([[1, 1, 1], [1, -1, -1], [-1, 1, -1], [-1, -1, 1]], float)
    >>> flat = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0.3, 0.3, 0.01]])
    >>> q = tet_quality(np.vstack([regular, flat]), np.array([[0, 2, 1, 3], [4, 5, 6, 7]]))
    >>> bool(abs(q[0] - 1) < 1e-9), bool(0 < q[1] < 0.1)
    (True, True)
    """
    with gmsh_model("quality") as gmsh:
        vol = gmsh.model.addDiscreteEntity(3)
        gmsh.model.mesh.addNodes(3, vol, np.arange(1, len(nodes) + 1), np.asarray(nodes, float).ravel())
        tags = np.arange(1, len(tets) + 1)
        gmsh.model.mesh.addElementsByType(vol, 4, tags, (np.asarray(tets) + 1).ravel())
        return np.asarray(gmsh.model.mesh.getElementQualities(tags, "minSICN"))


@contextmanager
def quiet_stdout():
    """Silence what C++ libraries (OpenCASCADE's STEP writer) print on file descriptor 1."""
    sys.stdout.flush()
    saved = os.dup(1)
    try:
        with open(os.devnull, "w") as null:
            os.dup2(null.fileno(), 1)
            yield
    finally:
        os.dup2(saved, 1)
        os.close(saved)
