"""Parametric eel geometry and its tetrahedral mesh (gmsh, OpenCASCADE kernel).

Coordinates (mm): the head tip is at x = 0 and the body runs toward -x; y is
dorsal (+) / ventral (-), z lateral. The section is a rounded rectangle
``height x width``; the tail tapers linearly to ``tail_tip_scale``. Each actuated
segment holds two chambers (cavities) on either side of the strain-limiting layer
``|z| < layer_half_thickness``; chamber ``2i`` is on the +z side of segment ``i``,
chamber ``2i+1`` on the -z side. The chamber section is the body section inset by
``wall`` and clipped to ``|z| >= chamber_z_min``; ``chamber_ribs`` solid ribs
across it split a chamber into slots that share its pressure (like the ribbed
chambers of the study's CAD, which keep the skin from ballooning).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.spatial import cKDTree

from ..config import GeometryConfig, MeshConfig
from ..errors import EelromError

REGIONS = ("silicone", "layer", "couple")
SILICONE, LAYER, COUPLE = 0, 1, 2


@dataclass
class EelMesh:
    """A tetrahedral mesh of the robot with everything the simulator needs.

    Attributes
    ----------
    nodes : (N, 3) float
        Rest positions (mm).
    tets : (E, 4) int
        Node indices, positively oriented.
    region : (E,) int
        0 silicone, 1 layer, 2 couple.
    tris : (T, 3) int
        Chamber wall triangles, normals (right hand rule) pointing out of the cavity.
    tri_chamber : (T,) int
        Chamber (0..5) of each triangle.
    pivots : (2,) int
        Fixed nodes: dorsal and ventral extremes of the head base.
    control_points : (P, 3) float
        Rest positions of the centerline control points (point 0 at the head tip).
    control_nodes : (P, k) int
        The k nodes nearest each control point; its output is their mean x-z.
    """

    nodes: np.ndarray
    tets: np.ndarray
    region: np.ndarray
    tris: np.ndarray
    tri_chamber: np.ndarray
    pivots: np.ndarray
    control_points: np.ndarray
    control_nodes: np.ndarray
    quality: np.ndarray = field(default_factory=lambda: np.zeros(0))

    @property
    def n_dof(self) -> int:
        return 3 * len(self.nodes)


def section_scale(x: np.ndarray | float, g: GeometryConfig) -> np.ndarray | float:
    """Section scale factor at x: 1 on the body, linear taper on the tail."""
    t = np.clip((np.asarray(x, float) - g.tail_taper_start) / (-g.length - g.tail_taper_start), 0.0, 1.0)
    return 1.0 - (1.0 - g.tail_tip_scale) * t


def chamber_boxes(g: GeometryConfig) -> list[tuple[float, float, float, float, float, float]]:
    """(x0, x1, y0, y1, z0, z1) of each chamber, in input order 0..5."""
    boxes = []
    z0, z1 = g.chamber_z_min, g.width / 2 - g.wall
    ya, yb = -(g.height / 2 - g.wall), g.height / 2 - g.wall
    for lo, hi in g.segments:
        xc = 0.5 * (lo + hi)
        xa, xb = xc - g.chamber_length / 2, xc + g.chamber_length / 2
        boxes.append((xa, xb, ya, yb, z0, z1))
        boxes.append((xa, xb, ya, yb, -z1, -z0))
    return boxes


def layer_spans(g: GeometryConfig) -> list[tuple[float, float]]:
    """x-ranges of the strain-limiting layer: the segments minus the couples."""
    spans = []
    for lo, hi in g.segments:
        for clo, chi in g.couples:
            if clo < hi and chi > lo:  # overlap: keep the part not under the couple
                if clo <= lo:
                    lo = max(lo, chi)
                elif chi >= hi:
                    hi = min(hi, clo)
        if hi > lo:
            spans.append((lo, hi))
    return spans


def _rounded_wire(occ, x: float, h: float, w: float, rc: float) -> int:
    """A closed wire: rounded rectangle in the plane x = const, extents h (y) and w (z)."""
    hy, hz = h / 2, w / 2
    rc = min(rc, hy, hz) * 0.999 if rc > 0 else 0.0
    if rc <= 0:
        pts = [occ.addPoint(x, sy * hy, sz * hz) for sy, sz in ((-1, -1), (-1, 1), (1, 1), (1, -1))]
        curves = [occ.addLine(pts[i], pts[(i + 1) % 4]) for i in range(4)]
        return occ.addWire(curves)
    # corners (y, z) counter-clockwise seen from +x
    corners = [(-hy + rc, hz - rc), (hy - rc, hz - rc), (hy - rc, -hz + rc), (-hy + rc, -hz + rc)]
    # each corner arc from angle a0 to a0+90 deg; points on the arc
    starts = [(-1, 0), (0, 1), (1, 0), (0, -1)]  # direction (dy, dz) of arc start from centre
    ends = [(0, 1), (1, 0), (0, -1), (-1, 0)]
    curves = []
    arc_ends = []
    for (cy, cz), (sy, sz), (ey, ez) in zip(corners, starts, ends):
        c = occ.addPoint(x, cy, cz)
        p0 = occ.addPoint(x, cy + rc * sy, cz + rc * sz)
        p1 = occ.addPoint(x, cy + rc * ey, cz + rc * ez)
        curves.append(occ.addCircleArc(p0, c, p1))
        arc_ends.append((p0, p1))
    wire = []
    for i in range(4):
        wire.append(curves[i])
        wire.append(occ.addLine(arc_ends[i][1], arc_ends[(i + 1) % 4][0]))
    return occ.addWire(wire)


def _prism(occ, x0: float, x1: float, h: float, w: float, rc: float, scale0: float = 1.0,
           scale1: float = 1.0) -> int:
    w0 = _rounded_wire(occ, x0, h * scale0, w * scale0, rc * scale0)
    w1 = _rounded_wire(occ, x1, h * scale1, w * scale1, rc * scale1)
    out = occ.addThruSections([w0, w1], makeSolid=True, makeRuled=True)
    return [t for d, t in out if d == 3][0]


def rib_spans(xa: float, xb: float, g: GeometryConfig) -> list[tuple[float, float]]:
    """x-ranges of the ribs of a chamber spanning [xa, xb]: equal slots between equal ribs."""
    n, t = g.chamber_ribs, g.rib_thickness
    slot = (xb - xa - n * t) / (n + 1)
    return [(xa + (i + 1) * slot + i * t, xa + (i + 1) * (slot + t)) for i in range(n)]


def _cut_ribs(occ, cavity: list, xa: float, xb: float, g: GeometryConfig) -> list:
    """The cavity with the ribs removed (``chamber_ribs + 1`` slot solids)."""
    if not g.chamber_ribs:
        return cavity
    big = g.height + g.width
    ribs = [(3, occ.addBox(lo, -big, -big, hi - lo, 2 * big, 2 * big)) for lo, hi in rib_spans(xa, xb, g)]
    slots, _ = occ.cut(cavity, ribs)
    return slots


def build_mesh(cfg: MeshConfig, verbose: bool = False) -> EelMesh:
    """Build the eel in gmsh and mesh it with linear tetrahedra."""
    import gmsh

    g = cfg.geometry
    owns = not gmsh.isInitialized()
    if owns:
        gmsh.initialize(interruptible=False)
    try:
        gmsh.option.setNumber("General.Terminal", 1 if verbose else 0)
        gmsh.option.setNumber("General.NumThreads", 1)
        gmsh.model.add("eel")
        occ = gmsh.model.occ
        # body: prism from the head tip to the start of the taper, then the tapered tail
        body = _prism(occ, 0.0, g.tail_taper_start, g.height, g.width, g.corner_radius)
        tail = _prism(occ, g.tail_taper_start, -g.length, g.height, g.width, g.corner_radius,
                      1.0, g.tail_tip_scale)
        fused, _ = occ.fuse([(3, body)], [(3, tail)])
        body_tags = [(3, t) for d, t in fused if d == 3]
        # chambers: inset section clipped to the chamber box
        chambers = []
        hi_in, w_in, rc_in = g.height - 2 * g.wall, g.width - 2 * g.wall, max(g.corner_radius - g.wall, 0.0)
        for (xa, xb, ya, yb, za, zb) in chamber_boxes(g):
            inset = _prism(occ, xb, xa, hi_in, w_in, rc_in)
            # clip only on the layer side: the inset section bounds the rest (no tangent cuts)
            big = g.height + g.width
            z_lo, z_hi = (za, big) if za > 0 else (-big, zb)
            box = occ.addBox(xa - 1, -big, z_lo, xb - xa + 2, 2 * big, z_hi - z_lo)
            inter, _ = occ.intersect([(3, inset)], [(3, box)])
            chambers.extend(_cut_ribs(occ, inter, xa, xb, g))
        cut, _ = occ.cut(body_tags, chambers)
        # partition tools: couples (whole section) and layer slabs
        big = 2 * max(g.height, g.width)
        tools = [occ.addBox(lo, -big, -big, hi - lo, 2 * big, 2 * big) for lo, hi in g.couples]
        tools += [occ.addBox(lo, -big, -g.layer_half_thickness, hi - lo, 2 * big, 2 * g.layer_half_thickness)
                  for lo, hi in layer_spans(g)]
        _, out_map = occ.fragment(cut, [(3, t) for t in tools])
        n_body = len(cut)
        body_pieces = {t for m in out_map[:n_body] for d, t in m if d == 3}
        all_vols = {t for d, t in occ.getEntities(3)}
        occ.remove([(3, t) for t in all_vols - body_pieces], recursive=True)
        occ.synchronize()

        vol_region = {}
        for t in body_pieces:
            cx, cy, cz = occ.getCenterOfMass(3, t)
            if any(lo - 1e-6 <= cx <= hi + 1e-6 for lo, hi in g.couples):
                vol_region[t] = COUPLE
            elif abs(cz) < g.layer_half_thickness and any(lo <= cx <= hi for lo, hi in g.segments):
                vol_region[t] = LAYER
            else:
                vol_region[t] = SILICONE

        # chamber wall surfaces: boundary surfaces inside a chamber's box
        eps = 1e-3 * g.length
        surf_chamber = {}
        for d, s in gmsh.model.getEntities(2):
            bb = gmsh.model.getBoundingBox(2, s)
            for c, (xa, xb, ya, yb, za, zb) in enumerate(chamber_boxes(g)):
                if (bb[0] >= xa - eps and bb[3] <= xb + eps and bb[1] >= ya - eps and bb[4] <= yb + eps
                        and bb[2] >= za - eps and bb[5] <= zb + eps):
                    surf_chamber[s] = c
        if len(set(surf_chamber.values())) != 6:
            raise EelromError("geometry error: could not find the six chamber cavities; check the chamber and wall sizes")

        # mesh size: fine on the chamber walls, growing to `size` over `refine_distance`
        fd = gmsh.model.mesh.field
        f_dist = fd.add("Distance")
        fd.setNumbers(f_dist, "SurfacesList", list(surf_chamber))
        f_thr = fd.add("Threshold")
        fd.setNumber(f_thr, "InField", f_dist)
        fd.setNumber(f_thr, "SizeMin", min(cfg.size_chamber, cfg.size))
        fd.setNumber(f_thr, "SizeMax", cfg.size)
        fd.setNumber(f_thr, "DistMin", 0.0)
        fd.setNumber(f_thr, "DistMax", max(cfg.refine_distance, 1e-9))
        fd.setAsBackgroundMesh(f_thr)
        gmsh.option.setNumber("Mesh.MeshSizeFromPoints", 0)
        gmsh.option.setNumber("Mesh.MeshSizeFromCurvature", 0)
        gmsh.option.setNumber("Mesh.MeshSizeExtendFromBoundary", 0)
        gmsh.option.setNumber("Mesh.MeshSizeMax", cfg.size)
        gmsh.option.setNumber("Mesh.Optimize", 1 if cfg.optimize else 0)
        gmsh.model.mesh.generate(3)

        node_tags, coords, _ = gmsh.model.mesh.getNodes()
        coords = coords.reshape(-1, 3)
        tets, region, tet_tags = [], [], []
        for t, reg in vol_region.items():
            etypes, etags, enodes = gmsh.model.mesh.getElements(3, t)
            for et, tg, nd in zip(etypes, etags, enodes):
                if et != 4:
                    continue
                tets.append(nd.reshape(-1, 4))
                region.append(np.full(len(tg), reg))
                tet_tags.append(tg)
        tris, tri_ch = [], []
        for s, c in surf_chamber.items():
            etypes, _, enodes = gmsh.model.mesh.getElements(2, s)
            for et, nd in zip(etypes, enodes):
                if et == 2:
                    tris.append(nd.reshape(-1, 3))
                    tri_ch.append(np.full(len(nd) // 3, c))
        tet_tags = np.concatenate(tet_tags)
        quality = gmsh.model.mesh.getElementQualities(tet_tags, "minSICN")
    finally:
        gmsh.model.remove() if gmsh.isInitialized() and gmsh.model.list() else None
        if owns:
            gmsh.finalize()

    tets = np.concatenate(tets)
    tris = np.concatenate(tris)
    # compact node numbering
    used = np.unique(tets)
    tag_to_row = {int(t): i for i, t in enumerate(node_tags)}
    rows = np.array([tag_to_row[int(t)] for t in used])
    new_index = {int(t): i for i, t in enumerate(used)}
    remap = np.vectorize(new_index.__getitem__, otypes=[np.int64])
    return finish_mesh(coords[rows], remap(tets), np.concatenate(region), remap(tris),
                       np.concatenate(tri_ch), cfg, np.asarray(quality))


def finish_mesh(nodes: np.ndarray, tets: np.ndarray, region: np.ndarray, tris: np.ndarray,
                tri_chamber: np.ndarray, cfg: MeshConfig, quality: np.ndarray | None = None) -> EelMesh:
    """Orient elements and chamber triangles, pick pivots and control-point neighbourhoods."""
    g = cfg.geometry
    tets = orient_tets(nodes, tets)
    tris = orient_tris_out_of_cavity(nodes, tets, tris)
    tree = cKDTree(nodes)
    _, piv = tree.query([[g.pivot_x, g.height / 2, 0.0], [g.pivot_x, -g.height / 2, 0.0]])
    xs = np.linspace(0.0, -g.length, cfg.n_control_points)
    cps = np.stack([xs, g.height / 2 * section_scale(xs, g), np.zeros_like(xs)], axis=1)
    k = min(cfg.nodes_per_point, len(nodes))
    _, near = tree.query(cps, k=k)
    near = np.asarray(near).reshape(len(cps), k)
    return EelMesh(nodes=nodes, tets=tets, region=region.astype(np.int8), tris=tris,
                   tri_chamber=tri_chamber.astype(np.int8), pivots=np.asarray(piv, dtype=np.int64),
                   control_points=cps, control_nodes=near.astype(np.int64),
                   quality=np.zeros(0) if quality is None else quality)


def tet_volumes(nodes: np.ndarray, tets: np.ndarray) -> np.ndarray:
    """Signed volumes, (E,)."""
    p = nodes[tets]
    return np.einsum("ij,ij->i", np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]), p[:, 3] - p[:, 0]) / 6.0


def orient_tets(nodes: np.ndarray, tets: np.ndarray) -> np.ndarray:
    tets = tets.copy()
    neg = tet_volumes(nodes, tets) < 0
    tets[neg, 0], tets[neg, 1] = tets[neg, 1].copy(), tets[neg, 0].copy()
    return tets


def orient_tris_out_of_cavity(nodes: np.ndarray, tets: np.ndarray, tris: np.ndarray) -> np.ndarray:
    """Flip each wall triangle so its normal points into the tetrahedron it bounds (out of the cavity)."""
    faces = np.sort(np.concatenate([tets[:, [1, 2, 3]], tets[:, [0, 2, 3]], tets[:, [0, 1, 3]], tets[:, [0, 1, 2]]]), axis=1)
    opposite = np.concatenate([tets[:, 0], tets[:, 1], tets[:, 2], tets[:, 3]])
    lookup = {tuple(f): o for f, o in zip(faces.tolist(), opposite.tolist())}
    tris = tris.copy()
    for i, t in enumerate(np.sort(tris, axis=1).tolist()):
        o = lookup.get(tuple(t))
        if o is None:
            raise EelromError("mesh error: a chamber triangle is not a face of any tetrahedron")
        a, b, c = nodes[tris[i]]
        if np.dot(np.cross(b - a, c - a), nodes[o] - a) < 0:
            tris[i, 1], tris[i, 2] = tris[i, 2], tris[i, 1]
    return tris
