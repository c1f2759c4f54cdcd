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

    Returns
    -------
    (n_dof,) ndarray
    """
    p = x.reshape(-1, 3)[tris]
    area_n = 0.5 * np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0])  # (T,3) area-weighted normal
    f = (tri_pressure[:, None] * area_n / 3.0)[:, None, :].repeat(3, axis=1)  # (T,3,3)
    dofs = (3 * tris[:, :, None] + np.arange(3)).ravel()
    return np.bincount(dofs, weights=f.ravel(), minlength=n_dof)


def cavity_volumes(x: np.ndarray, tris: np.ndarray, tri_cavity: np.ndarray, n_cavities: int) -> np.ndarray:
    """Volume of each closed cavity, (n_cavities,), from its wall triangles (normals out of the cavity).

    Returns
    -------
    (n_cavities,) ndarray
    """
    p = x.reshape(-1, 3)[tris]
    v = np.einsum("ij,ij->i", p[:, 0], np.cross(p[:, 1], p[:, 2])) / 6.0
    return np.bincount(tri_cavity, weights=v, minlength=n_cavities)

