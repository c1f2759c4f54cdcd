"""The robot as the simulator sees it: one tetrahedral mesh with named regions, chambers, inputs,
a fixed set and an output map, whichever source made it (the parametric eel, CAD parts, or a
volume mesh with chamber surfaces).

Inputs drive chambers through ``chamber_inputs`` (C, m): chamber ``c``'s pressure is
``(chamber_inputs @ u)[c]``. ``input_pairs`` lists antagonistic pairs ``(a, b)`` of inputs
with ``u_b = -u_a``. Output ``a * j + i`` is coordinate ``output_axes[i]`` of point ``j``
(the mean over its ``output_nodes``), so the eel's outputs are ``x_0, z_0, x_1, z_1, ...``.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import scipy.sparse as sp

from ..errors import InvalidArgument

AXES = "xyz"


@dataclass
class RobotMesh:
    """A tetrahedral mesh of the robot with everything the simulator needs.

    Attributes
    ----------
    nodes : (N, 3) float
        Rest positions (mm).
    tets : (E, 4) int
        Node indices, positively oriented.
    region : (E,) int
        Index into ``region_names`` of each element.
    region_names : tuple of str
        Region names, e.g. ``("silicone", "layer", "couple")``.
    tris : (T, 3) int
        Chamber wall triangles, normals (right-hand rule) pointing out of the cavity.
    tri_chamber : (T,) int
        Chamber of each triangle, 0..C-1.
    fixed_nodes : (F,) int
        Nodes held fixed.
    output_points : (P, 3) float
        Rest positions of the output points.
    output_nodes : (P, k) int
        The k nodes nearest each output point; its outputs are their mean coordinates.
    output_axes : (a,) int
        Coordinates (0 x, 1 y, 2 z) of each point that are outputs.
    chamber_inputs : (C, m) float
        Chamber pressures per unit input.
    input_pairs : (k, 2) int
        Antagonistic input pairs ``(a, b)``: ``u_b = -u_a``.
    input_lower : (m,) float
        Lowest pressure (kPa) of each input; ``-inf`` where only ``u_max`` bounds it.
    materials : (R, 3) float
        Young's modulus (kPa), Poisson ratio and total mass (kg) per region; (0, 3) when the
        simulation's material settings apply (the parametric eel).
    chamber_names : tuple of str
    quality : (E,) float
        gmsh's minSICN quality per element (empty when unknown).
    cavity_fit : dict
        Per chamber whose solid stood for a cavity the parts have: the solid's and the cavity's
        volume (mm^3) and area (mm^2) (not stored with the mesh arrays; the mesh summary has it).
    """

    nodes: np.ndarray
    tets: np.ndarray
    region: np.ndarray
    region_names: tuple[str, ...]
    tris: np.ndarray
    tri_chamber: np.ndarray
    fixed_nodes: np.ndarray
    output_points: np.ndarray
    output_nodes: np.ndarray
    output_axes: np.ndarray
    chamber_inputs: np.ndarray
    input_pairs: np.ndarray
    input_lower: np.ndarray
    materials: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    chamber_names: tuple[str, ...] = ()
    quality: np.ndarray = field(default_factory=lambda: np.zeros(0))
    cavity_fit: dict = field(default_factory=dict)

    @property
    def n_dof(self) -> int:
        return 3 * len(self.nodes)

    @property
    def n_inputs(self) -> int:
        return self.chamber_inputs.shape[1]

    @property
    def n_chambers(self) -> int:
        return self.chamber_inputs.shape[0]

    @property
    def n_outputs(self) -> int:
        return len(self.output_points) * len(self.output_axes)

    def output_names(self) -> list[str]:
        """``["x0", "z0", "x1", ...]``: one name per output row.

        Returns
        -------
        list of str
            (p,) names.
        """
        return [f"{AXES[a]}{j}" for j in range(len(self.output_points)) for a in self.output_axes]


#: arrays of a mesh artifact, in :class:`RobotMesh` field order (names and chamber names are attributes)
ARRAYS = ("nodes", "tets", "region", "tris", "tri_chamber", "fixed_nodes", "output_points", "output_nodes",
          "output_axes", "chamber_inputs", "input_pairs", "input_lower", "materials", "quality")


def output_matrix(mesh: RobotMesh) -> sp.csr_matrix:
    """Sparse output map (P a, 3N): row ``a j + i`` is the mean coordinate ``output_axes[i]`` of point j's nodes.

    Returns
    -------
    (P a, 3N) scipy.sparse.csr_matrix
    """
    p, k = mesh.output_nodes.shape
    axes = np.asarray(mesh.output_axes, int)
    a = len(axes)
    rows = np.repeat(a * np.arange(p)[:, None] + np.arange(a)[None, :], k, axis=1).ravel()
    cols = (3 * np.repeat(mesh.output_nodes, a, axis=0).reshape(p, a, k) + axes[None, :, None]).ravel()
    return sp.csr_matrix((np.full(len(rows), 1.0 / k), (rows, cols)), shape=(p * a, mesh.n_dof))


def nodes_near(nodes: np.ndarray, points: np.ndarray, k: int) -> np.ndarray:
    """The ``k`` nodes nearest each point, (P, k).

    Returns
    -------
    (P, k) int ndarray
    """
    from scipy.spatial import cKDTree

    k = min(k, len(nodes))
    _, near = cKDTree(nodes).query(np.asarray(points, float).reshape(-1, 3), k=k)
    return np.asarray(near, np.int64).reshape(len(points), k)


def tet_volumes(nodes: np.ndarray, tets: np.ndarray) -> np.ndarray:
    """Signed volumes, (E,).

    Returns
    -------
    (E,) ndarray
    """
    p = nodes[tets]
    return np.einsum("ij,ij->i", np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]), p[:, 3] - p[:, 0]) / 6.0


def orient_tets(nodes: np.ndarray, tets: np.ndarray) -> np.ndarray:
    """Tetrahedra (E, 4) with the first two vertices swapped where the volume was negative.

    Returns
    -------
    (E, 4) int ndarray
    """
    tets = tets.copy()
    neg = tet_volumes(nodes, tets) < 0
    tets[neg, 0], tets[neg, 1] = tets[neg, 1].copy(), tets[neg, 0].copy()
    return tets


def tet_faces(tets: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The four faces of every element, sorted, (4E, 3), and the vertex opposite each, (4E,).

    Returns
    -------
    faces : (4E, 3) int ndarray
    opposite : (4E,) int ndarray
    """
    faces = np.concatenate([tets[:, [1, 2, 3]], tets[:, [0, 2, 3]], tets[:, [0, 1, 3]], tets[:, [0, 1, 2]]])
    opposite = np.concatenate([tets[:, 0], tets[:, 1], tets[:, 2], tets[:, 3]])
    return np.sort(faces, axis=1), opposite


def boundary_faces(tets: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Faces that belong to one element only, (B, 3) sorted, and the vertex opposite each, (B,).

    Returns
    -------
    faces : (B, 3) int ndarray
    opposite : (B,) int ndarray
    """
    faces, opposite = tet_faces(tets)
    _, inv, counts = np.unique(faces, axis=0, return_inverse=True, return_counts=True)
    once = counts[inv.ravel()] == 1
    return faces[once], opposite[once]


def orient_tris_out_of_cavity(nodes: np.ndarray, tets: np.ndarray, tris: np.ndarray) -> np.ndarray:
    """Flip each wall triangle so its normal points into the tetrahedron it bounds (out of the cavity).

    Returns
    -------
    (T, 3) int
    """
    faces, opposite = tet_faces(tets)
    lookup = {tuple(f): o for f, o in zip(faces.tolist(), opposite.tolist())}
    tris = tris.copy()
    for i, t in enumerate(np.sort(tris, axis=1).tolist()):
        o = lookup.get(tuple(t))
        if o is None:
            raise InvalidArgument("mesh error: a chamber triangle is not a face of any tetrahedron")
        a, b, c = nodes[tris[i]]
        if np.dot(np.cross(b - a, c - a), nodes[o] - a) < 0:
            tris[i, 1], tris[i, 2] = tris[i, 2], tris[i, 1]
    return tris


def connected_parts(n_nodes: int, tets: np.ndarray) -> np.ndarray:
    """Component label of each element of the mesh's node-sharing graph, (E,).

    Returns
    -------
    (E,) int ndarray
    """
    from scipy.sparse.csgraph import connected_components

    e = len(tets)
    inc = sp.csr_matrix((np.ones(4 * e), (np.repeat(np.arange(e), 4), tets.ravel())), shape=(e, n_nodes))
    _, labels = connected_components(inc @ inc.T, directed=False)
    return labels


def node_masses(mesh: RobotMesh) -> np.ndarray:
    """Lumped mass per node (kg), (N,): each region's mass spread over its elements by volume.

    Returns
    -------
    (N,) ndarray
    """
    vol = tet_volumes(mesh.nodes, mesh.tets)
    region_vol = np.bincount(mesh.region, weights=vol, minlength=len(mesh.region_names))
    per_tet = mesh.materials[mesh.region, 2] * vol / region_vol[mesh.region]
    return np.bincount(mesh.tets.ravel(), weights=np.repeat(per_tet / 4, 4), minlength=len(mesh.nodes))
