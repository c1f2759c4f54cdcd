"""A robot from CAD parts: solids or closed surfaces fragmented into one conforming tetrahedral mesh.

All parts and chambers go into one OpenCASCADE fragment with ``mesh.tolerance`` as the
boolean tolerance, so parts that touch (an exported assembly, a plate set into a pocket) come
out sharing their interface faces, and faces that nearly coincide are fused. Each piece of the
fragment then belongs to the parts and chambers it came from:

- a piece of one part is body, with that part's region;
- a piece of a chamber is cavity, whether the parts still fill it (it is cut out) or already
  have it cut (the chamber solid fills the hole); its boundary faces are that chamber's walls;
- a piece of two parts, or of two chambers, is an overlap: an error.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..errors import RobotFileError
from .robot_file import CAD_SUFFIXES, RobotFile
from .surfaces import add_surface_solid, read_closed_surface


STEP_UNITS = {"mm": "MM", "m": "M"}  # OpenCASCADE's names of the robot file's units


class _Solids:
    """The solids of each CAD file, imported once however many parts and chambers take from it."""

    def __init__(self, occ):
        self.occ, self.files, self.taken = occ, {}, {}

    def of(self, path: Path, what: str) -> list[tuple[int, str]]:
        """(volume tag, name or '') of each solid of ``path``, in the file's order."""
        if path not in self.files:
            self.files[path] = _import(self.occ, path, what)
        return self.files[path]

    def take(self, path: Path, what: str, solids: list | None) -> list[int]:
        """The volume tags of ``solids`` (names or indices; None: all) of ``path``, each taken once."""
        have = self.of(path, what)
        if solids is None:
            picked = [t for t, _ in have]
        else:
            picked = []
            names = [n for _, n in have]
            for s in solids:
                if isinstance(s, int):
                    if not 0 <= s < len(have):
                        raise RobotFileError(f"{what}: {path.name} has {len(have)} solids (0..{len(have) - 1}), "
                                             f"not {s}; eelrom mesh --list-solids {path} lists them")
                    picked.append(have[s][0])
                elif names.count(s) == 1:
                    picked.append(have[names.index(s)][0])
                else:
                    known = ", ".join(repr(n) for n in names if n) or "none"
                    raise RobotFileError(f"{what}: {path.name} has {'several solids' if s in names else 'no solid'} "
                                         f"named {s!r} (names: {known}); choose by index (eelrom mesh --list-solids)")
        for t in picked:
            if (path, t) in self.taken:
                raise RobotFileError(f"{what} and {self.taken[path, t]} take the same solid of {path.name}")
            self.taken[path, t] = what
        return picked

    def drop_untaken(self) -> None:
        """Remove the solids of the files that no part or chamber took."""
        rest = [(3, t) for path, have in self.files.items() for t, _ in have if (path, t) not in self.taken]
        if rest:
            self.occ.remove(rest, recursive=True)


def _import(occ, path: Path, what: str) -> list[tuple[int, str]]:
    """(volume tag, name) of each solid of one CAD file or closed surface (names: '' where none)."""
    import gmsh

    if path.suffix.lower() in CAD_SUFFIXES:
        try:
            ents = occ.importShapes(str(path), highestDimOnly=True)
        except Exception as exc:
            raise RobotFileError(f"{what} {path} could not be read by OpenCASCADE: {exc}") from None
        vols = [t for d, t in ents if d == 3]
        if not vols:
            raise RobotFileError(f"{what} {path} holds no solid (only {sorted({d for d, _ in ents})}-dimensional "
                                 "shapes); export the part as a solid")
        occ.synchronize()
        return [(t, gmsh.model.getEntityName(3, t).rsplit("/", 1)[-1]) for t in vols]
    return [(add_surface_solid(occ, read_closed_surface(path, what)), "")]


def list_solids(path: Path, units: str = "mm") -> list[dict]:
    """The solids of a CAD file (an exported assembly): index, name (from the STEP file where it
    names them), volume and bounding box, in ``units``.

    Returns
    -------
    list of dict
        ``index``, ``name``, ``volume``, ``min`` (3,), ``max`` (3,).
    """
    from .gmsh_mesh import gmsh_model

    with gmsh_model("solids") as gmsh:
        gmsh.option.setString("Geometry.OCCTargetUnit", STEP_UNITS[units])
        gmsh.option.setNumber("Geometry.OCCImportLabels", 1)
        out = []
        for i, (t, name) in enumerate(_import(gmsh.model.occ, Path(path), "file")):
            box = gmsh.model.occ.getBoundingBox(3, t)
            out.append({"index": i, "name": name, "volume": gmsh.model.occ.getMass(3, t),
                        "min": box[:3], "max": box[3:]})
    return out


def mesh_parts(robot: RobotFile, base: Path, verbose: bool = False):
    """Mesh the parts and chambers of ``robot`` (files relative to ``base``), in file units.

    Returns
    -------
    nodes : (N, 3) float
    tets : (E, 4) int
    region : (E,) int
        Index of each element's region in ``region_names``.
    region_names : list of str
    tris : (T, 3) int
        Wall triangles.
    tri_chamber : (T,) int
        Chamber (index into ``robot.chambers``) of each.
    quality : (E,) float
    part_of_tet : (E,) int
        The part each element came from.
    """
    from .gmsh_mesh import gmsh_model, read_mesh, set_sizes

    m = robot.mesh
    with gmsh_model(robot.name, verbose) as gmsh:
        occ = gmsh.model.occ
        gmsh.option.setNumber("Geometry.ToleranceBoolean", m.tolerance)
        gmsh.option.setNumber("Geometry.OCCFixSmallFaces", 1)
        gmsh.option.setString("Geometry.OCCTargetUnit", STEP_UNITS[robot.units])  # what the STEP header says, in file units
        # the names and colours of a STEP assembly (XCAF) only where solids are chosen by name: their
        # transfer takes most of an import (0.27 s instead of 1.6 s for one of the eel's parts)
        named = any(isinstance(s, str) for x in (*robot.parts, *robot.chambers) for s in (x.solids or []))
        gmsh.option.setNumber("Geometry.OCCImportLabels", int(named))
        solids = _Solids(occ)
        part_vols = [solids.take(base / p.file, f"part {p.region}", p.solids) for p in robot.parts]
        chamber_vols = [None if c.file is None else solids.take(base / c.file, f"chamber {c.name}", c.solids)
                        for c in robot.chambers]
        solids.drop_untaken()
        chamber_vols, cavity_fit = _cavities_of_parts(gmsh, robot, part_vols, chamber_vols)
        inputs = [(i, t) for i, vols in enumerate(part_vols) for t in vols]
        inputs += [(len(robot.parts) + c, t) for c, vols in enumerate(chamber_vols) for t in vols]
        try:
            _, out_map = occ.fragment([(3, t) for _, t in inputs], [], removeTool=True)
        except Exception as exc:
            raise RobotFileError(f"OpenCASCADE could not fragment the parts and chambers of {robot.name}: {exc}; "
                                 "try a larger mesh.tolerance") from None
        occ.synchronize()
        vol_part, vol_chamber = _owners(occ, robot, inputs, out_map)
        walls = _chamber_walls(gmsh, robot, vol_part, vol_chamber)
        missing = [c.name for i, c in enumerate(robot.chambers) if i not in walls.values()]
        if missing:
            raise RobotFileError(f"chamber {missing[0]} has no wall inside the body; is it inside a part?")
        occ.remove([(3, t) for t in vol_chamber], recursive=False)
        occ.synchronize()
        set_sizes(gmsh, list(walls), m.size, m.size_chamber or m.size, m.refine_distance, m.optimize)
        try:
            gmsh.model.mesh.generate(3)
        except Exception as exc:
            raise RobotFileError(_refusal(gmsh, str(exc).splitlines()[0], robot, vol_part, walls)) from None
        regions = sorted({p.region for p in robot.parts}, key=[p.region for p in robot.parts].index)
        vol_index = {t: i for i, t in enumerate(vol_part)}
        nodes, tets, vol_of_tet, tris, tri_chamber, quality = read_mesh(gmsh, vol_index, walls)
    part_of_tet = np.array([vol_part[t] for t in vol_index])[vol_of_tet]
    region = np.array([regions.index(p.region) for p in robot.parts])[part_of_tet]
    return nodes, tets, region, regions, tris, tri_chamber, quality, part_of_tet, cavity_fit


def _owners(occ, robot: RobotFile, inputs: list[tuple[int, int]], out_map: list) -> tuple[dict, dict]:
    """Who owns each fragment volume: ``inputs`` are (owner, volume tag) before the fragmentation
    (owners below len(parts) are parts, the others chambers), ``out_map`` its pieces per input.

    Returns
    -------
    vol_part : {volume tag: part index} of the body's volumes
    vol_chamber : {volume tag: chamber index} of the chambers' volumes

    Raises
    ------
    RobotFileError
        When two chambers overlap, or two parts by more than 1e-6 of the whole.
    """
    owners: dict[int, set[int]] = {}
    for (owner, _), pieces in zip(inputs, out_map):
        for d, t in pieces:
            if d == 3:
                owners.setdefault(t, set()).add(owner)
    total = sum(occ.getMass(3, t) for t in owners)
    n_parts = len(robot.parts)
    vol_part, vol_chamber = {}, {}
    for t, own in owners.items():
        parts = sorted(o for o in own if o < n_parts)
        chambers = sorted(o - n_parts for o in own if o >= n_parts)
        overlap = occ.getMass(3, t)
        if len(chambers) > 1:
            names = " and ".join(robot.chambers[c].name for c in chambers)
            raise RobotFileError(f"chambers {names} overlap ({overlap:.4g} cubic {robot.units}); "
                                 "each chamber must be a separate cavity")
        if chambers:
            vol_chamber[t] = chambers[0]
            continue
        if len(parts) > 1 and overlap > 1e-6 * total:
            names = " and ".join(robot.parts[p].file for p in parts)
            raise RobotFileError(f"parts {names} overlap ({overlap:.4g} cubic {robot.units}); a point of "
                                 "the body must belong to one part")
        vol_part[t] = parts[0]
    return vol_part, vol_chamber


def _cavities_of_parts(gmsh, robot: RobotFile, part_vols: list[list[int]],
                       chamber_vols: list[list[int] | None]) -> tuple[list[list[int]], dict]:
    """Each chamber's solid, where the parts already have its cavity replaced by that cavity.

    A part's inner shells are its cavities. A chamber given by points takes the cavities containing
    them (inner shells of the parts' union: a pocket a plate closes counts); each solid of a chamber
    given by a file takes the part cavity it overlaps most, if any (the solid, which may lack the
    cavity's fillets or inlet, is then dropped and the walls are the part's), else it stays a solid
    for the fragment to cut out of the parts. Cavities no chamber takes stay holes.

    A solid that fills its cavity exactly (to 1e-6 of its volume) is kept: the fragment fuses its
    faces with the parts', as it does for a chamber the parts still fill.

    Returns
    -------
    chamber_vols : the volume tags of each chamber
    cavity_fit : {chamber name: {volume_solid, volume_cavity, area_solid, area_cavity}} for the
        chambers whose solid was replaced by a cavity (file units)
    """
    occ = gmsh.model.occ
    every = [t for vols in part_vols for t in vols]
    if any(v is None for v in chamber_vols):  # a cavity by point may be closed by several parts: their union's
        cavities = _enclosed_cavities(gmsh, every)
    else:  # a chamber solid stands for a cavity cut in its part (no boolean of the whole assembly)
        cavities = [c for t in every for c in _enclosed_cavities(gmsh, [t])]
    out, fit, taken = [], {}, {}
    for c, vols in zip(robot.chambers, chamber_vols):
        if vols is None:
            keep, picks, replaced = [], _cavities_at_points(gmsh, c, cavities), []
        else:
            keep, picks, replaced = _cavities_of_solids(gmsh, vols, cavities)
        if replaced:
            fit[c.name] = {"volume_solid": sum(occ.getMass(3, v) for v in replaced),
                           "volume_cavity": sum(occ.getMass(3, t) for t in picks),
                           "area_solid": sum(_area(gmsh, v) for v in replaced),
                           "area_cavity": sum(_area(gmsh, t) for t in picks)}
            occ.remove([(3, v) for v in replaced], recursive=True)
        for t in picks:
            if t in taken:
                raise RobotFileError(f"chambers {taken[t]} and {c.name} are the same cavity")
            taken[t] = c.name
        out.append(keep + picks)
    spare = [(3, t) for t in cavities if t not in taken]
    if spare:
        occ.remove(spare, recursive=True)
    occ.synchronize()
    return out, fit


def _cavities_at_points(gmsh, chamber, cavities: list[int]) -> list[int]:
    """The cavities (volume tags) that contain the chamber's point or points, one per point.

    Returns
    -------
    list of int
    """
    points = [chamber.point] if isinstance(chamber.point[0], (int, float)) else list(chamber.point)
    picks = []
    for pt in points:
        inside = [t for t in cavities if gmsh.model.isInside(3, t, list(pt))]
        if not inside:
            raise RobotFileError(f"chamber {chamber.name}: no cavity of the parts contains the point "
                                 f"({', '.join(f'{v:.4g}' for v in pt)})")
        picks.append(inside[0])
    return picks


def _cavities_of_solids(gmsh, vols: list[int], cavities: list[int]) -> tuple[list[int], list[int], list[int]]:
    """Each solid of a chamber (a slot) and the cavity it overlaps most.

    Returns
    -------
    keep : the solids that stay (they overlap no cavity, or fill theirs exactly to 1e-6)
    picks : the cavities that stand for the other solids, each once
    replaced : those other solids
    """
    occ = gmsh.model.occ
    keep, picks, replaced = [], [], []
    for v in vols:
        shares = [_overlap(occ, v, t) for t in cavities]
        best = int(np.argmax(shares)) if shares else -1
        own = occ.getMass(3, v)
        if best < 0 or shares[best] <= 0:
            keep.append(v)
            continue
        cavity = cavities[best]
        if abs(shares[best] - own) <= 1e-6 * own and abs(occ.getMass(3, cavity) - own) <= 1e-6 * own:
            keep.append(v)  # a solid that fills its cavity exactly stays itself
        else:
            picks.append(cavity)
            replaced.append(v)
    return keep, list(dict.fromkeys(picks)), replaced  # two pieces of one solid in one cavity take it once


def _area(gmsh, tag: int) -> float:
    """The boundary area of volume ``tag``."""
    return sum(gmsh.model.occ.getMass(2, s) for _, s in gmsh.model.getBoundary([(3, tag)], oriented=False))


def _overlap(occ, v: int, t: int) -> float:
    """The volume common to volumes ``v`` and ``t`` (0 when their bounding boxes are apart)."""
    a, b = occ.getBoundingBox(3, v), occ.getBoundingBox(3, t)
    if any(a[i] > b[i + 3] or b[i] > a[i + 3] for i in range(3)):
        return 0.0
    common, _ = occ.intersect([(3, v)], [(3, t)], removeObject=False, removeTool=False)
    occ.synchronize()
    out = sum(occ.getMass(3, x) for d, x in common if d == 3)
    occ.remove(common, recursive=True)
    return out


def _enclosed_cavities(gmsh, volumes: list[int]) -> list[int]:
    """Solids (new volume tags) of the cavities the parts enclose: the inner shells of their union,
    whether one part has the cavity cut or several bound it (a pocket closed by a plate)."""
    occ = gmsh.model.occ
    if len(volumes) == 1 and len(occ.getSurfaceLoops(volumes[0])[1]) < 2:
        return []  # one solid, one shell: nothing enclosed
    union = occ.copy([(3, t) for t in volumes])
    if len(union) > 1:
        union, _ = occ.fuse(union[:1], union[1:])
    occ.synchronize()
    out, scratch = [], []
    for _, t in union:
        _, shells = occ.getSurfaceLoops(t)
        if len(shells) < 2:
            continue
        size = [np.prod(np.subtract(*np.split(np.array(_box_of(gmsh, s)), 2)[::-1])) for s in shells]
        for i, faces in enumerate(shells):
            if i != int(np.argmax(size)):
                v = occ.addVolume([occ.addSurfaceLoop(list(faces), sewing=False)])
                out.append(occ.copy([(3, v)])[0][1])  # its own faces, apart from the union's
                scratch.append((3, v))
    occ.remove(scratch + list(union), recursive=True)
    occ.synchronize()
    return out


def _box_of(gmsh, surfaces) -> list[float]:
    """The bounding box (6,) of surfaces."""
    boxes = np.array([gmsh.model.getBoundingBox(2, s) for s in surfaces])
    return [*boxes[:, :3].min(0), *boxes[:, 3:].max(0)]


def _chamber_walls(gmsh, robot: RobotFile, vol_part: dict, vol_chamber: dict) -> dict[int, int]:
    """Surface tag -> chamber of every face between a chamber's cavity and the body.

    Raises if a cavity face borders nothing (the chamber reaches outside the body) or another
    chamber's cavity (two chambers touch).
    """
    walls = {}
    for t, c in vol_chamber.items():
        for _, s in gmsh.model.getBoundary([(3, t)], oriented=False):
            up, _ = gmsh.model.getAdjacencies(2, s)
            others = [v for v in up if v != t]
            name = robot.chambers[c].name
            if not others:
                lo = gmsh.model.getBoundingBox(2, s)
                raise RobotFileError(f"chamber {name} is not inside the body: its face near "
                                     f"({lo[0]:.4g}, {lo[1]:.4g}, {lo[2]:.4g}) is on the outside")
            other = others[0]
            if other in vol_chamber and vol_chamber[other] != c:
                raise RobotFileError(f"chambers {name} and {robot.chambers[vol_chamber[other]].name} touch; "
                                     "leave a wall between them")
            if other in vol_part:
                walls[s] = c
    return walls


def _refusal(gmsh, message: str, robot: RobotFile, vol_part: dict, walls: dict) -> str:
    """The sentence for a mesher error ``message``: the surfaces it names, each with the parts
    (or chamber walls) on its two sides and where it is, and the settings to change."""
    import re

    tags = [int(t) for t in re.findall(r"surface (\d+)", message)]
    where = []
    for s in dict.fromkeys(tags):
        try:
            up, _ = gmsh.model.getAdjacencies(2, s)
            lo = gmsh.model.getBoundingBox(2, s)
        except Exception:
            continue
        sides = sorted({robot.parts[vol_part[v]].file for v in up if v in vol_part})
        if s in walls:
            sides.append(f"chamber {robot.chambers[walls[s]].name}")
        elif len(up) == 1:
            sides.append("the outside")
        where.append(f"surface {s} ({' | '.join(sides)}, near ({lo[0]:.4g}, {lo[1]:.4g}, {lo[2]:.4g}))")
    names = ", ".join(p.file for p in robot.parts) if not where else " and ".join(where)
    return (f"gmsh could not mesh {robot.name} ({message}) at {names}; nearly coincident faces are "
            f"fused within mesh.tolerance ({robot.mesh.tolerance:g} {robot.units}): raise it above their "
            "distance, or change mesh.size")
