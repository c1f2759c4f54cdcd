"""Chamber pressure: follower loads on the current cavity walls, and cavity volumes.

Input ``u_j`` (kPa) is the pressure in chamber ``j``; a chamber wall triangle's
normal (right-hand rule) points out of its cavity, into the material, so the
load on the wall is ``+p n dA`` shared equally by its three nodes.
"""

from __future__ import annotations

import numpy as np


def pressure_force(x: np.ndarray, tris: np.ndarray, tri_pressure: np.ndarray, n_dof: int) -> np.ndarray:
    """Follower pressure load (3N,) on the current triangles; normals point away from the cavity.

    Parameters
    ----------
    x : (3N,) current positions
    tris : (T, 3) triangles
    tri_pressure : (T,) pressure acting on each triangle (kPa)
    """
    p = x.reshape(-1, 3)[tris]
    area_n = 0.5 * np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0])  # (T,3) area-weighted normal
    f = (tri_pressure[:, None] * area_n / 3.0)[:, None, :].repeat(3, axis=1)  # (T,3,3)
    dofs = (3 * tris[:, :, None] + np.arange(3)).ravel()
    return np.bincount(dofs, weights=f.ravel(), minlength=n_dof)


def cavity_volumes(x: np.ndarray, tris: np.ndarray, tri_cavity: np.ndarray, n_cavities: int) -> np.ndarray:
    """Volume of each closed cavity, (n_cavities,), from its wall triangles (normals out of the cavity)."""
    p = x.reshape(-1, 3)[tris]
    v = np.einsum("ij,ij->i", p[:, 0], np.cross(p[:, 1], p[:, 2])) / 6.0
    return np.bincount(tri_cavity, weights=v, minlength=n_cavities)


def pressure_stiffness(x: np.ndarray, tris: np.ndarray, tri_pressure: np.ndarray, n_dof: int):
    """Derivative of :func:`pressure_force` with respect to the positions, (3N, 3N) sparse.

    With ``n = (b-a) x (c-a)`` each corner gets ``p n / 6``; ``dn/da = [c-b]_x``,
    ``dn/db = [a-c]_x``, ``dn/dc = [b-a]_x`` (``[v]_x`` the cross-product matrix).
    Summed over a closed cavity the matrix is symmetric.
    """
    import scipy.sparse as sp

    p = x.reshape(-1, 3)[tris]
    a, b, c = p[:, 0], p[:, 1], p[:, 2]
    vs = np.stack([c - b, a - c, b - a], axis=1)  # (T, 3 corners, 3)
    skew = np.zeros(vs.shape[:2] + (3, 3))
    skew[..., 0, 1], skew[..., 0, 2] = -vs[..., 2], vs[..., 1]
    skew[..., 1, 0], skew[..., 1, 2] = vs[..., 2], -vs[..., 0]
    skew[..., 2, 0], skew[..., 2, 1] = -vs[..., 1], vs[..., 0]
    blocks = (tri_pressure[:, None, None, None] / 6.0) * skew  # (T, corner j, 3, 3): d f_i / d x_j (same for all i)
    t = len(tris)
    dofs = 3 * tris[:, :, None] + np.arange(3)  # (T, 3, 3)
    rows = np.broadcast_to(dofs[:, :, None, :, None], (t, 3, 3, 3, 3))  # i-corner, j-corner, r, c
    cols = np.broadcast_to(dofs[:, None, :, None, :], (t, 3, 3, 3, 3))
    vals = np.broadcast_to(blocks[:, None], (t, 3, 3, 3, 3))
    return sp.csr_matrix((vals.ravel(), (rows.ravel(), cols.ravel())), shape=(n_dof, n_dof))
