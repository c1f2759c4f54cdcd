"""CAD files of the example robots, written as a CAD user exports an assembly: one STEP file per part.

``write_finger`` writes a pneumatic bending finger (mm): a silicone body x in [0, 80] with a
16 x 18 section (y in [-8, 8], z in [-8, 10]), a strain-limiting plate set into a pocket near
its bottom face, a rigid clamp block touching its base, and two chambers in a row above the
plate (one input pressurizes both). The front chamber is cut out of the body part (the chamber
solid fills the hole); the back one is not (the mesh stage cuts it). ``examples/finger/robot.yaml``
imports them.
"""

from __future__ import annotations

from pathlib import Path
from typing import Callable

from .gmsh_mesh import gmsh_model, quiet_stdout
from ..fem.params import EelGeometry, Material, MeshSizes

FINGER_BODY = (0.0, -8.0, -8.0, 80.0, 16.0, 18.0)
FINGER_POCKET = (2.0, -6.0, -6.0, 76.0, 12.0, 2.5)
FINGER_FRONT = (6.0, -5.0, -1.5, 32.0, 10.0, 8.5)
FINGER_BACK = (42.0, -5.0, -1.5, 32.0, 10.0, 8.5)
FINGER_CLAMP = (-6.0, -10.0, -10.0, 6.0, 20.0, 22.0)


def _body(occ) -> None:
    body = occ.addBox(*FINGER_BODY)
    occ.cut([(3, body)], [(3, occ.addBox(*FINGER_POCKET)), (3, occ.addBox(*FINGER_FRONT))])


#: name -> builder(occ) that adds the part's solid
FINGER_PARTS: dict[str, Callable] = {
    "body": _body,
    "plate": lambda occ: occ.addBox(*FINGER_POCKET),
    "clamp": lambda occ: occ.addBox(*FINGER_CLAMP),
    "chamber_front": lambda occ: occ.addBox(*FINGER_FRONT),
    "chamber_back": lambda occ: occ.addBox(*FINGER_BACK),
}


def write_parts(parts: dict[str, Callable], out: Path, suffix: str = ".step") -> list[Path]:
    """One CAD file per part in ``out``; returns their paths."""
    out.mkdir(parents=True, exist_ok=True)
    paths = []
    for name, build in parts.items():
        with gmsh_model(name) as gmsh:
            build(gmsh.model.occ)
            gmsh.model.occ.synchronize()
            path = out / f"{name}{suffix}"
            with quiet_stdout():
                gmsh.write(str(path))
            paths.append(path)
    return paths


def write_finger(out: Path) -> list[Path]:
    """The finger's parts as STEP files in ``out``."""
    return write_parts(FINGER_PARTS, Path(out))


def write_eel(g: EelGeometry, sizes: MeshSizes, out: Path, assembly: bool = False) -> Path:
    """The parametric eel ``g``, meshed at ``sizes``, as a CAD user would export it: one STEP file per
    body piece (silicone between the couples and layer slabs, the layer slabs, the couples; the
    silicone pieces have their cavities cut), one per chamber (its slots), and the robot file that
    imports them with the eel's materials, pivots, inputs and dorsal output points. ``assembly``:
    instead one STEP file of every body piece (``parts/eel.step``) whose parts take their solids by
    index, and chambers given by a point inside each cavity (no chamber files).

    Returns
    -------
    Path
        The robot file, ``out/robot.yaml``.
    """
    import yaml

    from .geometry import REGIONS, body_pieces, chamber_solids

    out = Path(out)
    (out / "parts").mkdir(parents=True, exist_ok=True)
    with gmsh_model("eel-pieces") as gmsh:
        pieces = body_pieces(gmsh.model.occ, g)
        order = sorted(pieces, key=lambda t: -gmsh.model.occ.getCenterOfMass(3, t)[0])  # head first
        regions = [pieces[t] for t in order]
        n_chambers = len(chamber_solids(gmsh.model.occ, g))

    def piece(k):
        def build(occ):
            tags = body_pieces(occ, g)
            keep = sorted(tags, key=lambda t: -occ.getCenterOfMass(3, t)[0])[k]
            occ.remove([(3, t) for t in tags if t != keep])
        return build

    def chamber(c):
        def build(occ):
            solids = chamber_solids(occ, g)
            occ.remove([v for i, s in enumerate(solids) if i != c for v in s], recursive=True)
        return build

    names = [f"{REGIONS[r]}_{k:02d}" for k, r in enumerate(regions)]
    if assembly:
        points = _eel_assembly(g, out / "parts" / "eel.step", n_chambers)
    else:
        write_parts({n: piece(k) for k, n in enumerate(names)}, out / "parts")
        write_parts({f"chamber_{c}": chamber(c) for c in range(n_chambers)}, out / "parts")
    mat = Material()
    young = {"silicone": mat.young_silicone, "layer": mat.young_layer, "couple": mat.young_couple}
    with gmsh_model("eel-volume") as gmsh:
        occ = gmsh.model.occ
        volume = sum(occ.getMass(3, t) for t in body_pieces(occ, g))  # mm^3
    density = mat.total_mass / (volume * 1e-9)  # kg/m^3: the eel's mass spread by volume
    robot = {
        "name": "eel", "units": "mm",
        "parts": [{"file": f"parts/{n}.step", "region": REGIONS[r],
                   "material": {"young": young[REGIONS[r]], "poisson": mat.poisson, "density": density}}
                  for n, r in zip(names, regions)],
        "chambers": [{"name": f"chamber{c}", "file": f"parts/chamber_{c}.step"} for c in range(n_chambers)],
        "inputs": [{"chambers": [f"chamber{c}"]} for c in range(n_chambers)],
        "antagonistic": [[2 * i, 2 * i + 1] for i in range(n_chambers // 2)],
        "fixed": {"points": [[g.pivot_x, g.height / 2, 0.0], [g.pivot_x, -g.height / 2, 0.0]]},
        "outputs": {"centerline": {"n": sizes.n_control_points, "axis": "x", "start": "max",
                                   "snap": {"axis": "y", "side": "max"}},
                    "coordinates": ["x", "z"], "nodes_per_point": sizes.nodes_per_point},
        "mesh": {"size": sizes.size, "size_chamber": sizes.size_chamber, "refine_distance": sizes.refine_distance,
                 "tolerance": 1e-3, "optimize": sizes.optimize},
    }
    if assembly:
        for k, part in enumerate(robot["parts"]):
            part.update(file="parts/eel.step", solids=[k])
        robot["chambers"] = [{"name": f"chamber{c}", "point": p} for c, p in enumerate(points)]
    path = out / "robot.yaml"
    path.write_text("# the parametric eel as STEP parts, written by `eelrom example eel DIR`\n"
                    + yaml.safe_dump(robot, sort_keys=False))
    return path


def _eel_assembly(g: EelGeometry, path: Path, n_chambers: int) -> list[list[float]]:
    """Every body piece of the eel in one STEP file, head first (a solid's index is its piece's in
    :func:`write_eel`'s order); returns a point inside each slot of each chamber."""
    from .geometry import body_pieces, chamber_solids

    path.parent.mkdir(parents=True, exist_ok=True)
    with gmsh_model("eel-assembly") as gmsh:
        occ = gmsh.model.occ
        tags = body_pieces(occ, g)
        order = sorted(tags, key=lambda t: -occ.getCenterOfMass(3, t)[0])
        for t in order:  # copies take new tags in head-first order, the file's order
            occ.copy([(3, t)])
        occ.remove([(3, t) for t in tags], recursive=True)
        occ.synchronize()
        with quiet_stdout():
            gmsh.write(str(path))
    with gmsh_model("eel-chambers") as gmsh:
        occ = gmsh.model.occ
        points = []
        for c, slots in enumerate(chamber_solids(occ, g)[:n_chambers]):
            occ.synchronize()
            points.append([[float(x) for x in occ.getCenterOfMass(3, v)] for _, v in slots])
            if not all(gmsh.model.isInside(3, v, p) for (_, v), p in zip(slots, points[-1])):
                raise RuntimeError(f"a slot of chamber {c} does not contain its centre")
    return points


def write_sofa(robot_yaml: Path, out: Path, mesh=None, stl_size: float | None = None) -> Path:
    """The robot of ``robot_yaml`` (CAD parts) as a SOFA SoftRobots scene's files: the volume mesh
    (``volume.msh``, gmsh 2.2, one physical group per region) and one STL per chamber, tessellated
    from the chamber's CAD solid on its own (not from the volume mesh), and the robot file that
    imports them.

    Returns
    -------
    Path
        The robot file, ``out/robot.yaml``.
    """
    import meshio
    import numpy as np
    import yaml

    from .robot_file import load_robot_file
    from .from_file import build_robot

    robot_yaml, out = Path(robot_yaml), Path(out)
    out.mkdir(parents=True, exist_ok=True)
    robot = load_robot_file(robot_yaml)
    mesh = build_robot(robot_yaml) if mesh is None else mesh
    phys = (np.asarray(mesh.region) + 1).astype(int)
    meshio.write(out / "volume.msh", meshio.Mesh(
        mesh.nodes, [("tetra", mesh.tets)], cell_data={"gmsh:physical": [phys], "gmsh:geometrical": [phys]},
        field_data={n: np.array([i + 1, 3]) for i, n in enumerate(mesh.region_names)}),
        file_format="gmsh22", binary=False)
    size = stl_size or (robot.mesh.size_chamber or robot.mesh.size) / 2
    for c in robot.chambers:
        with gmsh_model(f"stl-{c.name}") as gmsh:
            gmsh.model.occ.importShapes(str(robot_yaml.parent / c.file))
            gmsh.model.occ.synchronize()
            gmsh.option.setNumber("Mesh.MeshSizeMax", size)
            gmsh.option.setNumber("Mesh.MeshSizeFromCurvature", 24)
            gmsh.model.mesh.generate(2)
            gmsh.write(str(out / f"{c.name}.stl"))
    materials = {}
    for p in robot.parts:
        materials.setdefault(p.region, p.material.model_dump(exclude_none=True))
    data = robot.model_dump(mode="json", exclude_none=True, exclude={"parts"})
    data["volume_mesh"] = {"file": "volume.msh", "regions": {n: materials[n] for n in mesh.region_names}}
    data["chambers"] = [{"name": c.name, "file": f"{c.name}.stl"} for c in robot.chambers]
    path = out / "robot.yaml"
    path.write_text(f"# {robot.name} as a volume mesh and chamber surfaces, written by eelrom\n"
                    + yaml.safe_dump(data, sort_keys=False))
    return path


def eel_round_trip(sizes: MeshSizes, work: Path, target_deg: float = 15.0, assembly: bool = False) -> dict:
    """The parametric eel meshed at ``sizes`` against itself through the CAD and SOFA paths.

    Writes the eel's STEP parts and robot file (:func:`write_eel`) and its SOFA files
    (:func:`write_sofa`) under ``work`` and meshes all three at the same sizes; ``assembly``: also
    the eel as one STEP file whose chambers are its cavities, given by points (``assembly_*`` keys:
    node count, region and cavity volumes against the parametric mesh, segment bend).

    Returns
    -------
    dict
        ``region_rel`` (per region, ``|CAD / parametric - 1|`` of its volume), ``cavity_cad_rel``,
        ``bend_param``, ``bend_cad``, ``bend_rel`` (segment 1's static bend under the antagonistic
        pressure ``a_high`` that bends the parametric mesh by ``target_deg``), ``cavity_sofa_rel`` and
        ``load_sofa_rel`` (largest ``|SOFA / CAD - 1|`` of a chamber's volume and total pressure load),
        node counts and meshing seconds.
    """
    import numpy as np

    from .from_file import build_robot
    from .geometry import build_mesh
    from ..fem.pressure import cavity_volumes, pressure_force
    from ..fem.robot_mesh import tet_volumes
    from ..fem.trials import build_simulator, calibrate_high_amplitude, segment_bend_deg

    import time

    g = EelGeometry()
    t0 = time.perf_counter()
    param = build_mesh(g, sizes)
    t_param = time.perf_counter() - t0
    cad_yaml = write_eel(g, sizes, work / "cad")
    t0 = time.perf_counter()
    cad = build_robot(cad_yaml)
    t_cad = time.perf_counter() - t0
    sofa = build_robot(write_sofa(cad_yaml, work / "sofa", mesh=cad))
    n = cad.n_chambers
    out = {"param_nodes": len(param.nodes), "cad_nodes": len(cad.nodes), "param_s": t_param, "cad_s": t_cad}
    out["region_rel"] = [float(abs(b / a - 1)) for a, b in zip(*(np.bincount(m.region, weights=tet_volumes(m.nodes, m.tets))
                                                         for m in (param, cad)))]
    cav = [cavity_volumes(m.nodes.ravel(), m.tris, m.tri_chamber.astype(int), n) for m in (param, cad, sofa)]
    out["cavity_cad_rel"] = np.abs(cav[1] / cav[0] - 1).max()
    out["cavity_sofa_rel"] = np.abs(cav[2] / cav[1] - 1).max()

    def loads(m):
        return [np.abs(pressure_force(m.nodes.ravel(), m.tris[m.tri_chamber == c], np.ones((m.tri_chamber == c).sum()),
                                      m.n_dof)).sum() for c in range(n)]

    out["load_sofa_rel"] = float(np.max(np.abs(np.array(loads(sofa)) / np.array(loads(cad)) - 1)))
    cal = calibrate_high_amplitude(build_simulator(param), param, g, target_deg)
    u = np.zeros(6)
    u[0], u[1] = cal["amplitude_high"], -cal["amplitude_high"]
    meshes = [param, cad]
    if assembly:
        one = build_robot(write_eel(g, sizes, work / "assembly", assembly=True))
        meshes.append(one)
        vols = [np.bincount(m.region, weights=tet_volumes(m.nodes, m.tets)) for m in (param, one)]
        out.update(assembly_nodes=len(one.nodes), assembly_region_rel=[float(abs(b / a - 1)) for a, b in zip(*vols)],
                   assembly_cavity_rel=float(np.abs(cavity_volumes(one.nodes.ravel(), one.tris, one.tri_chamber.astype(int), n)
                                                    / cav[0] - 1).max()))
    bends = []
    for m in meshes:
        sim = build_simulator(m)
        bends.append(abs(segment_bend_deg(sim.static_solve(u, tol=1e-6), m, 0, g)))
    out.update(a_high=cal["amplitude_high"], bend_param=bends[0], bend_cad=bends[1], bend_rel=abs(bends[1] / bends[0] - 1))
    if assembly:
        out.update(bend_assembly=bends[2], bend_assembly_rel=abs(bends[2] / bends[0] - 1))
    return out
