"""Structured tetrahedral meshes for tests (independent of gmsh)."""

import numpy as np

from eelrom.fem.robot_mesh import orient_tets


def box_mesh(nx: int, ny: int, nz: int, lx: float, ly: float, lz: float):
    """A box [0,lx]x[0,ly]x[0,lz] split into nx*ny*nz hexahedra of 6 tetrahedra each.

    Returns nodes (N, 3) and tets (E, 4).
    """
    xs, ys, zs = np.linspace(0, lx, nx + 1), np.linspace(0, ly, ny + 1), np.linspace(0, lz, nz + 1)
    gx, gy, gz = np.meshgrid(xs, ys, zs, indexing="ij")
    nodes = np.stack([gx.ravel(), gy.ravel(), gz.ravel()], axis=1)
    i, j, k = np.meshgrid(np.arange(nx), np.arange(ny), np.arange(nz), indexing="ij")
    i, j, k = i.ravel(), j.ravel(), k.ravel()

    def idx(a, b, c):
        return ((i + a) * (ny + 1) + (j + b)) * (nz + 1) + (k + c)

    corners = [idx(a, b, c) for a, b, c in
               [(0, 0, 0), (1, 0, 0), (1, 1, 0), (0, 1, 0), (0, 0, 1), (1, 0, 1), (1, 1, 1), (0, 1, 1)]]
    split = [(0, 1, 2, 6), (0, 2, 3, 6), (0, 3, 7, 6), (0, 7, 4, 6), (0, 4, 5, 6), (0, 5, 1, 6)]
    tets = np.concatenate([np.stack([corners[q] for q in t], axis=1) for t in split])
    return nodes, orient_tets(nodes, tets)
