"""Closed triangle surfaces (STL, OBJ, PLY, OFF) read with trimesh, checked, and turned into solids."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..errors import RobotFileError


def read_closed_surface(path: Path, what: str):
    """A watertight, consistently wound trimesh.Trimesh read from ``path``, its vertices merged by
    position as SOFA's loaders merge them (an OBJ's vertices split at texture seams or normals are
    one vertex).

    Raises
    ------
    RobotFileError
        The file does not parse, or the surface is open, not manifold or has no volume;
        the message says where.
    """
    import trimesh

    try:
        mesh = trimesh.load(str(path), force="mesh", process=True)
    except Exception as exc:  # trimesh raises many kinds on a bad file
        raise RobotFileError(f"{what} {path} could not be read as a surface: {exc}") from None
    if not isinstance(mesh, trimesh.Trimesh) or len(mesh.faces) == 0:
        raise RobotFileError(f"{what} {path} holds no triangles")
    mesh.merge_vertices(merge_tex=True, merge_norm=True)
    edges = np.sort(mesh.edges, axis=1)
    uniq, counts = np.unique(edges, axis=0, return_counts=True)
    if (counts > 2).any():
        e = uniq[counts > 2][0]
        raise RobotFileError(f"{what} {path} is not manifold: {int((counts > 2).sum())} edges have more than two "
                             f"faces, e.g. the edge at {_where(mesh.vertices[e].mean(0))}")
    if (counts == 1).any():
        e = uniq[counts == 1][0]
        raise RobotFileError(f"{what} {path} is not closed: {int((counts == 1).sum())} edges have one face, "
                             f"e.g. the edge at {_where(mesh.vertices[e].mean(0))}")
    if not mesh.is_winding_consistent:
        raise RobotFileError(f"{what} {path} is not consistently oriented (its faces' windings disagree)")
    if mesh.volume < 0:
        mesh.invert()
    if not mesh.volume > 0:
        raise RobotFileError(f"{what} {path} encloses no volume")
    return mesh


def _where(p: np.ndarray) -> str:
    return "(" + ", ".join(f"{v:.4g}" for v in p) + ")"


def add_surface_solid(occ, mesh) -> int:
    """An OpenCASCADE solid bounded by the triangles of ``mesh`` (closed); returns its volume tag.

    Each triangle becomes a planar face, so the mesher keeps every triangle edge: the
    surface's own resolution bounds the element size on it.
    """
    pts = [occ.addPoint(*map(float, v)) for v in mesh.vertices]
    lines: dict[tuple[int, int], int] = {}

    def line(a: int, b: int) -> int:
        key = (min(a, b), max(a, b))
        if key not in lines:
            lines[key] = occ.addLine(pts[key[0]], pts[key[1]])
        return lines[key] if a < b else -lines[key]

    faces = []
    for a, b, c in mesh.faces.tolist():
        loop = occ.addCurveLoop([line(a, b), line(b, c), line(c, a)])
        faces.append(occ.addPlaneSurface([loop]))
    return occ.addVolume([occ.addSurfaceLoop(faces)])
