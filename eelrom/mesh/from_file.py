"""The robot a robot file describes: mesh it (CAD parts) or read it (volume mesh), then select
the fixed set and the output points, and map chambers to inputs."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..errors import RobotFileError
from .robot_file import AXES_INDEX, UNIT_MM, RobotFile, load_robot_file
from .gmsh_mesh import tet_quality
from ..fem.robot_mesh import (RobotMesh, connected_parts, nodes_near, orient_tets, orient_tris_out_of_cavity,
                         tet_volumes)

#: bodies smaller or larger than this (mm) are taken for a wrong ``units``
PLAUSIBLE_SIZE_MM = (5.0, 50_000.0)


def build_robot(path: str | Path, verbose: bool = False) -> RobotMesh:
    """The :class:`RobotMesh` of a robot file, in mm.

    Raises
    ------
    RobotFileError
        One sentence naming the file and what to change, for any robot eelrom cannot build.
    """
    path = Path(path)
    robot = load_robot_file(path)
    base = path.parent
    if robot.parts:
        from .cad import mesh_parts

        nodes, tets, region, names, tris, tri_chamber, quality, part_of_tet, cavity_fit = mesh_parts(robot, base, verbose)
    else:
        from .volume_import import locate_walls, read_volume_mesh, remesh_volume

        nodes, tets, region, names = read_volume_mesh(robot, base)
        tets = _checked_orientation(nodes, tets, path)
        if robot.volume_mesh.remesh:
            if len(names) > 1:
                raise RobotFileError(f"{path.name}: volume_mesh.remesh keeps the mesh's boundary, not the interfaces "
                                     f"between its {len(names)} regions; remesh a one-region mesh, or give CAD parts")
            nodes, tets = remesh_volume(nodes, tets, robot.mesh.size, robot.mesh.optimize)
            tets, region = _checked_orientation(nodes, tets, path), np.zeros(len(tets), int)
        tris, tri_chamber = locate_walls(robot, base, nodes, tets)
        quality, part_of_tet, cavity_fit = None, np.zeros(len(tets), int), {}
    scale = UNIT_MM[robot.units]
    nodes = nodes * scale
    _check_size(nodes, robot, path)
    _check_connected(nodes, tets, part_of_tet, robot, path)
    tets = orient_tets(nodes, tets)
    if quality is None:  # an imported volume mesh: its elements' quality, as the mesher's carry theirs
        quality = tet_quality(nodes, tets)
    tris = orient_tris_out_of_cavity(nodes, tets, tris)
    materials = _materials(robot, names, nodes, tets, region)
    fixed = select_fixed(robot, nodes, path)
    points = output_points(robot, nodes, path)
    chamber_inputs = np.zeros((len(robot.chambers), robot.n_inputs))
    chamber_index = {c.name: i for i, c in enumerate(robot.chambers)}
    for j, inp in enumerate(robot.inputs):
        for name in inp.chambers:
            chamber_inputs[chamber_index[name], j] = 1.0
    return RobotMesh(nodes=nodes, tets=tets, region=region.astype(np.int16), region_names=tuple(names),
                     tris=tris, tri_chamber=tri_chamber.astype(np.int16), fixed_nodes=fixed,
                     output_points=points, output_nodes=nodes_near(nodes, points, robot.outputs.nodes_per_point),
                     output_axes=np.array([AXES_INDEX[a] for a in robot.outputs.coordinates]),
                     chamber_inputs=chamber_inputs,
                     input_pairs=np.array(robot.antagonistic, np.int64).reshape(-1, 2),
                     input_lower=np.array([-np.inf if i.min_pressure is None else i.min_pressure
                                           for i in robot.inputs]), materials=materials,
                     chamber_names=tuple(c.name for c in robot.chambers), quality=quality,
                     cavity_fit={n: {k: v * (scale ** 3 if k.startswith("volume") else scale ** 2) for k, v in f.items()}
                                 for n, f in cavity_fit.items()})


def _checked_orientation(nodes: np.ndarray, tets: np.ndarray, path: Path) -> np.ndarray:
    """Tetrahedra of an imported mesh, all flipped if all were negative; mixed or flat ones are errors."""
    vol = tet_volumes(nodes, tets)
    scale = np.abs(vol).mean()
    flat = np.abs(vol) <= 1e-9 * scale
    if flat.any():
        i = int(np.flatnonzero(flat)[0])
        raise RobotFileError(f"volume mesh {path.name}: {int(flat.sum())} tetrahedra are degenerate (zero volume), "
                             f"e.g. element {i} at {_fmt(nodes[tets[i]].mean(0))}; remesh it")
    neg = vol < 0
    if neg.all():
        return tets[:, [1, 0, 2, 3]]
    if neg.any() and (neg.sum() < len(neg)):
        # a mesher orients all elements alike: a few of the other sign are inverted elements
        minority = neg if neg.sum() < len(neg) / 2 else ~neg
        i = int(np.flatnonzero(minority)[0])
        raise RobotFileError(f"volume mesh {path.name}: {int(minority.sum())} of {len(tets)} tetrahedra are "
                             f"inverted, e.g. element {i} at {_fmt(nodes[tets[i]].mean(0))}; remesh it")
    return tets


def _check_size(nodes: np.ndarray, robot: RobotFile, path: Path) -> None:
    size = float(np.ptp(nodes, axis=0).max())
    lo, hi = PLAUSIBLE_SIZE_MM
    if not lo <= size <= hi:
        other = "m" if robot.units == "mm" else "mm"
        raise RobotFileError(f"robot file {path.name}: the body is {size:.3g} mm long in units {robot.units}; "
                             f"if its files are in {other}, set units: {other}")


def _check_connected(nodes: np.ndarray, tets: np.ndarray, part_of_tet: np.ndarray, robot: RobotFile,
                     path: Path) -> None:
    labels = connected_parts(len(nodes), tets)
    n = labels.max() + 1
    if n == 1:
        return
    sizes = np.bincount(labels)
    small = labels == np.argmin(sizes)
    if robot.parts:
        loose = sorted({robot.parts[p].file for p in np.unique(part_of_tet[small])})
        raise RobotFileError(f"robot file {path.name}: the body falls into {n} pieces; {', '.join(loose)} does not "
                             f"touch the rest (a gap larger than mesh.tolerance = {robot.mesh.tolerance:g} "
                             f"{robot.units})")
    raise RobotFileError(f"volume mesh {robot.volume_mesh.file} falls into {n} unconnected pieces")


def _materials(robot: RobotFile, names: list[str], nodes: np.ndarray, tets: np.ndarray,
               region: np.ndarray) -> np.ndarray:
    """(R, 3): Young's modulus (kPa), Poisson ratio, total mass (kg) of each region."""
    if robot.parts:
        by_region = {}
        for p in robot.parts:
            prev = by_region.setdefault(p.region, p.material)
            if prev != p.material:
                raise RobotFileError(f"region {p.region} is given two materials; give each region one")
    else:
        by_region = robot.volume_mesh.regions
    vol = np.bincount(region, weights=tet_volumes(nodes, tets), minlength=len(names))  # mm^3
    out = np.empty((len(names), 3))
    for i, name in enumerate(names):
        m = by_region[name]
        out[i] = m.young, m.poisson, m.mass if m.mass is not None else m.density * vol[i] * 1e-9
    return out


def select_fixed(robot: RobotFile, nodes: np.ndarray, path: Path) -> np.ndarray:
    """The fixed nodes (F,): the union of the box, the points and the plane of ``robot.fixed``."""
    f, s = robot.fixed, UNIT_MM[robot.units]
    chosen = np.zeros(len(nodes), bool)
    if f.box is not None:
        inside = np.all((nodes >= np.array(f.box.min) * s) & (nodes <= np.array(f.box.max) * s), axis=1)
        if not inside.any():
            raise RobotFileError(f"robot file {path.name}: the fixed box {f.box.min}-{f.box.max} holds no node")
        chosen |= inside
    for p in f.points:
        d = np.linalg.norm(nodes - np.array(p) * s, axis=1)
        if f.radius is not None:
            near = d <= f.radius * s
            if not near.any():
                raise RobotFileError(f"robot file {path.name}: no node is within {f.radius:g} {robot.units} of the "
                                     f"fixed point {list(p)} (the nearest is {d.min() / s:.3g} away)")
            chosen |= near
        else:
            chosen[np.argmin(d)] = True
    if f.plane is not None:
        c = nodes[:, AXES_INDEX[f.plane.axis]]
        edge = c.min() if f.plane.side == "min" else c.max()
        chosen |= np.abs(c - edge) <= f.plane.tolerance * s
    return np.flatnonzero(chosen).astype(np.int64)


def output_points(robot: RobotFile, nodes: np.ndarray, path: Path) -> np.ndarray:
    """(P, 3) output points: the listed ones, or the centerline's slice centres."""
    o, s = robot.outputs, UNIT_MM[robot.units]
    if o.points:
        pts = np.array(o.points, float) * s
        d = np.linalg.norm(nodes[nodes_near(nodes, pts, 1)[:, 0]] - pts, axis=1)
        far = d > 2 * robot.mesh.size * s
        if far.any():
            i = int(np.flatnonzero(far)[0])
            raise RobotFileError(f"robot file {path.name}: output point {list(o.points[i])} is {d[i] / s:.3g} "
                                 f"{robot.units} from the nearest node, outside the body")
        return pts
    cl = o.centerline
    ax = AXES_INDEX[cl.axis]
    c = nodes[:, ax]
    ends = (c.min(), c.max()) if cl.start == "min" else (c.max(), c.min())
    stations = np.linspace(*ends, cl.n)
    half = max(abs(ends[1] - ends[0]) / (cl.n - 1) / 2, 0.5 * robot.mesh.size * s)
    pts = np.empty((cl.n, 3))
    others = [a for a in range(3) if a != ax]
    for i, x in enumerate(stations):
        sl = nodes[np.abs(c - x) <= half]
        if not len(sl):
            raise RobotFileError(f"robot file {path.name}: the centerline's point {i} ({cl.axis} = {x / s:.4g} "
                                 f"{robot.units}) has no body around it; give outputs.points instead")
        pts[i, ax] = x
        pts[i, others] = 0.5 * (sl[:, others].min(0) + sl[:, others].max(0))
        if cl.snap is not None:
            k = AXES_INDEX[cl.snap.axis]
            pts[i, k] = sl[:, k].min() if cl.snap.side == "min" else sl[:, k].max()
    return pts


def _fmt(p: np.ndarray) -> str:
    return "(" + ", ".join(f"{v:.4g}" for v in p) + ")"
