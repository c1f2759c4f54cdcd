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

import numpy as np

from ..errors import InvalidArgument
from ..fem.params import EelGeometry, MeshSizes
from ..fem.robot_mesh import RobotMesh, nodes_near, orient_tets, orient_tris_out_of_cavity

REGIONS = ("silicone", "layer", "couple")
SILICONE, LAYER, COUPLE = 0, 1, 2


def section_scale(x: np.ndarray | float, g: EelGeometry) -> np.ndarray | float:
    """Section scale factor at x: 1 on the body, linear taper on the tail."""
    t = np.clip((np.asarray(x, float) - g.tail_taper_start) / (-g.length - g.tail_taper_start), 0.0, 1.0)
    return 1.0 - (1.0 - g.tail_tip_scale) * t


def chamber_boxes(g: EelGeometry) -> list[tuple[float, float, float, float, float, float]]:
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


def layer_spans(g: EelGeometry) -> list[tuple[float, float]]:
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


def rib_spans(xa: float, xb: float, g: EelGeometry) -> list[tuple[float, float]]:
    """x-ranges of the ribs of a chamber spanning [xa, xb]: equal slots between equal ribs."""
    n, t = g.chamber_ribs, g.rib_thickness
    slot = (xb - xa - n * t) / (n + 1)
    return [(xa + (i + 1) * slot + i * t, xa + (i + 1) * (slot + t)) for i in range(n)]


def _cut_ribs(occ, cavity: list, xa: float, xb: float, g: EelGeometry) -> list:
    """The cavity with the ribs removed (``chamber_ribs + 1`` slot solids)."""
    if not g.chamber_ribs:
        return cavity
    big = g.height + g.width
    ribs = [(3, occ.addBox(lo, -big, -big, hi - lo, 2 * big, 2 * big)) for lo, hi in rib_spans(xa, xb, g)]
    slots, _ = occ.cut(cavity, ribs)
    return slots


def chamber_solids(occ, g: EelGeometry) -> list[list[tuple[int, int]]]:
    """The cavity of each chamber (in input order) as OpenCASCADE solids: its slots between the ribs."""
    out = []
    hi_in, w_in, rc_in = g.height - 2 * g.wall, g.width - 2 * g.wall, max(g.corner_radius - g.wall, 0.0)
    for (xa, xb, ya, yb, za, zb) in chamber_boxes(g):
        inset = _prism(occ, xb, xa, hi_in, w_in, rc_in)
        # clip only on the layer side: the inset section bounds the rest (no tangent cuts)
        big = g.height + g.width
        z_lo, z_hi = (za, big) if za > 0 else (-big, zb)
        box = occ.addBox(xa - 1, -big, z_lo, xb - xa + 2, 2 * big, z_hi - z_lo)
        inter, _ = occ.intersect([(3, inset)], [(3, box)])
        out.append(_cut_ribs(occ, inter, xa, xb, g))
    return out


def body_pieces(occ, g: EelGeometry) -> dict[int, int]:
    """Build the eel's body with its cavities cut, split into couples, layer slabs and silicone.

    Returns
    -------
    dict
        Volume tag -> region (SILICONE, LAYER or COUPLE) of each piece.
    """
    # body: prism from the head tip to the start of the taper, then the tapered tail
    body = _prism(occ, 0.0, g.tail_taper_start, g.height, g.width, g.corner_radius)
    tail = _prism(occ, g.tail_taper_start, -g.length, g.height, g.width, g.corner_radius, 1.0, g.tail_tip_scale)
    fused, _ = occ.fuse([(3, body)], [(3, tail)])
    body_tags = [(3, t) for d, t in fused if d == 3]
    cut, _ = occ.cut(body_tags, [c for ch in chamber_solids(occ, g) for c in ch])
    # partition tools: couples (whole section) and layer slabs
    big = 2 * max(g.height, g.width)
    tools = [occ.addBox(lo, -big, -big, hi - lo, 2 * big, 2 * big) for lo, hi in g.couples]
    tools += [occ.addBox(lo, -big, -g.layer_half_thickness, hi - lo, 2 * big, 2 * g.layer_half_thickness)
              for lo, hi in layer_spans(g)]
    _, out_map = occ.fragment(cut, [(3, t) for t in tools])
    pieces = {t for m in out_map[:len(cut)] for d, t in m if d == 3}
    occ.remove([(3, t) for d, t in occ.getEntities(3) if t not in pieces], recursive=True)
    occ.synchronize()
    vol_region = {}
    for t in sorted(pieces):
        cx, cy, cz = occ.getCenterOfMass(3, t)
        if any(lo - 1e-6 <= cx <= hi + 1e-6 for lo, hi in g.couples):
            vol_region[t] = COUPLE
        elif abs(cz) < g.layer_half_thickness and any(lo <= cx <= hi for lo, hi in g.segments):
            vol_region[t] = LAYER
        else:
            vol_region[t] = SILICONE
    return vol_region


def build_mesh(g: EelGeometry = EelGeometry(), sizes: MeshSizes = MeshSizes(), verbose: bool = False) -> RobotMesh:
    """Build the eel in gmsh and mesh it with linear tetrahedra.

    Returns
    -------
    RobotMesh
        The eel: regions silicone / layer / couple, six chambers in three antagonistic
        pairs, two pivot nodes, ``sizes.n_control_points`` dorsal output points (x, z).

    Examples
    --------
    >>> from eelrom.fem.params import MeshSizes
    >>> mesh = build_mesh(sizes=MeshSizes(size=120.0, size_chamber=60.0))  # doctest: +SKIP
    >>> mesh.n_inputs  # doctest: +SKIP
    6
    """
    from .gmsh_mesh import gmsh_model, read_mesh, set_sizes

    with gmsh_model("eel", verbose) as gmsh:
        occ = gmsh.model.occ
        vol_region = body_pieces(occ, g)

        # chamber wall surfaces: boundary surfaces inside a chamber's box
        eps = 1e-3 * g.length
        surf_chamber = {}
        for d, s in gmsh.model.getEntities(2):
            bb = gmsh.model.getBoundingBox(2, s)
            for c, (xa, xb, ya, yb, za, zb) in enumerate(chamber_boxes(g)):
                if (bb[0] >= xa - eps and bb[3] <= xb + eps and bb[1] >= ya - eps and bb[4] <= yb + eps
                        and bb[2] >= za - eps and bb[5] <= zb + eps):
                    surf_chamber[s] = c
        if len(set(surf_chamber.values())) != 2 * len(g.segments):
            raise InvalidArgument(f"geometry error: could not find the {2 * len(g.segments)} chamber cavities; "
                              "check the chamber and wall sizes")

        set_sizes(gmsh, list(surf_chamber), sizes.size, sizes.size_chamber, sizes.refine_distance, sizes.optimize)
        gmsh.model.mesh.generate(3)
        nodes, tets, region, tris, tri_ch, quality = read_mesh(gmsh, vol_region, surf_chamber)
    return finish_mesh(nodes, tets, region, tris, tri_ch, g, sizes, quality)


def finish_mesh(nodes: np.ndarray, tets: np.ndarray, region: np.ndarray, tris: np.ndarray,
                tri_chamber: np.ndarray, g: EelGeometry, sizes: MeshSizes,
                quality: np.ndarray | None = None) -> RobotMesh:
    """The eel's robot: oriented elements and walls, two pivots, dorsal output points, chamber inputs in pairs.

    Returns
    -------
    RobotMesh
    """
    tets = orient_tets(nodes, tets)
    tris = orient_tris_out_of_cavity(nodes, tets, tris)
    piv = nodes_near(nodes, [[g.pivot_x, g.height / 2, 0.0], [g.pivot_x, -g.height / 2, 0.0]], 1)[:, 0]
    xs = np.linspace(0.0, -g.length, sizes.n_control_points)
    cps = np.stack([xs, g.height / 2 * section_scale(xs, g), np.zeros_like(xs)], axis=1)
    n_chambers = 2 * len(g.segments)
    return RobotMesh(nodes=nodes, tets=tets, region=region.astype(np.int8), region_names=REGIONS, tris=tris,
                     tri_chamber=tri_chamber.astype(np.int8), fixed_nodes=np.asarray(piv, dtype=np.int64),
                     output_points=cps, output_nodes=nodes_near(nodes, cps, sizes.nodes_per_point),
                     output_axes=np.array([0, 2]), chamber_inputs=np.eye(n_chambers),
                     input_pairs=np.arange(n_chambers).reshape(-1, 2), input_lower=np.full(n_chambers, -np.inf),
                     chamber_names=tuple(f"chamber{c}" for c in range(n_chambers)),
                     quality=np.zeros(0) if quality is None else quality)
