"""Compiled (numba) element loop: rotations, corotational forces and the tangent in one pass.

:func:`corotational_pass` does per element what :mod:`eelrom.robot.fem` does with
numpy (and is tested against it): the rotation ``R`` ('polar' by scaled Newton
iteration on the deformation gradient, or SOFA's 'large' edge frame), the force
``-R K0 (R^T x_e - X_e)``, and ``R K0 R^T`` summed straight into the CSR data of
the fixed pattern. One pass over the elements replaces several batched numpy
kernels and their (E, 12, 12) temporaries.
"""

from __future__ import annotations

import numpy as np
from numba import njit


@njit(cache=True, inline="always")
def _inv3(a, out):
    c00 = a[1, 1] * a[2, 2] - a[1, 2] * a[2, 1]
    c01 = a[1, 2] * a[2, 0] - a[1, 0] * a[2, 2]
    c02 = a[1, 0] * a[2, 1] - a[1, 1] * a[2, 0]
    det = a[0, 0] * c00 + a[0, 1] * c01 + a[0, 2] * c02
    inv = 1.0 / det
    out[0, 0] = c00 * inv
    out[1, 0] = c01 * inv
    out[2, 0] = c02 * inv
    out[0, 1] = (a[0, 2] * a[2, 1] - a[0, 1] * a[2, 2]) * inv
    out[1, 1] = (a[0, 0] * a[2, 2] - a[0, 2] * a[2, 0]) * inv
    out[2, 1] = (a[0, 1] * a[2, 0] - a[0, 0] * a[2, 1]) * inv
    out[0, 2] = (a[0, 1] * a[1, 2] - a[0, 2] * a[1, 1]) * inv
    out[1, 2] = (a[0, 2] * a[1, 0] - a[0, 0] * a[1, 2]) * inv
    out[2, 2] = (a[0, 0] * a[1, 1] - a[0, 1] * a[1, 0]) * inv
    return det


@njit(cache=True)
def polar_rotation(f, r):
    """Rotation factor of the 3x3 matrix ``f`` (det > 0) by scaled Newton iteration; writes ``r``."""
    inv = np.empty((3, 3))
    r[:, :] = f
    for _ in range(30):
        det = _inv3(r, inv)
        if det <= 0.0:
            return False
        nr = 0.0
        ni = 0.0
        for i in range(3):
            for j in range(3):
                nr += r[i, j] * r[i, j]
                ni += inv[i, j] * inv[i, j]
        g = (ni / nr) ** 0.25
        change = 0.0
        for i in range(3):
            for j in range(3):
                v = 0.5 * (g * r[i, j] + inv[j, i] / g)
                change += (v - r[i, j]) ** 2
                r[i, j] = v
        if change < 1e-26:
            break
    return True


@njit(cache=True, inline="always")
def _at_b(a, b, out):
    """``out = a^T b`` for a, b (12, 3)."""
    for i in range(3):
        for j in range(3):
            s = 0.0
            for k in range(12):
                s += a[k, i] * b[k, j]
            out[i, j] = s


@njit(cache=True)
def _project_rigid(x, tet, ke, rot, jac, jinv, y, w, z, wz):
    """``ke <- P ke P`` in place, ``P = I - T T^T / 4 - Rot J^-1 Rot^T`` (rigid motions of the element at x).

    ``ke`` annihilates translations (``ke T = 0``), so with ``Y = ke Rot``,
    ``W = Rot J^-1`` and ``Z = Rot^T Y``: ``P ke P = ke - Y W^T - W Y^T + W Z W^T``.
    The result has zero net force and moment about the current configuration, so
    the implicit step and the stiffness-proportional damping conserve angular momentum.
    ``rot, y, w, wz`` (12, 3) and ``jac, jinv, z`` (3, 3) are scratch, allocated once per pass.
    """
    c0 = 0.25 * (x[tet[0], 0] + x[tet[1], 0] + x[tet[2], 0] + x[tet[3], 0])
    c1 = 0.25 * (x[tet[0], 1] + x[tet[1], 1] + x[tet[2], 1] + x[tet[3], 1])
    c2 = 0.25 * (x[tet[0], 2] + x[tet[1], 2] + x[tet[2], 2] + x[tet[3], 2])
    for a in range(4):  # velocity of node a under spin omega: omega x d_a = Rot_a omega, Rot_a = -skew(d_a)
        d0, d1, d2 = x[tet[a], 0] - c0, x[tet[a], 1] - c1, x[tet[a], 2] - c2
        rot[3 * a, 0], rot[3 * a, 1], rot[3 * a, 2] = 0.0, d2, -d1
        rot[3 * a + 1, 0], rot[3 * a + 1, 1], rot[3 * a + 1, 2] = -d2, 0.0, d0
        rot[3 * a + 2, 0], rot[3 * a + 2, 1], rot[3 * a + 2, 2] = d1, -d0, 0.0
    _at_b(rot, rot, jac)
    _inv3(jac, jinv)
    for i in range(12):
        for j in range(3):
            sy = 0.0
            for k in range(12):
                sy += ke[i, k] * rot[k, j]
            y[i, j] = sy
            w[i, j] = rot[i, 0] * jinv[0, j] + rot[i, 1] * jinv[1, j] + rot[i, 2] * jinv[2, j]
    _at_b(rot, y, z)
    for i in range(12):
        for j in range(3):
            wz[i, j] = w[i, 0] * z[0, j] + w[i, 1] * z[1, j] + w[i, 2] * z[2, j]
    for i in range(12):
        for j in range(12):
            s = 0.0
            for k in range(3):
                s += -y[i, k] * w[j, k] - w[i, k] * y[j, k] + wz[i, k] * w[j, k]
            ke[i, j] += s


@njit(cache=True)
def corotational_pass(x, tets, rest, polar, k0, x_rest, slots, nnz, want_matrix, project):
    """Forces (3N,) and tangent CSR data (nnz,) at positions ``x`` (N, 3).

    Parameters
    ----------
    x : (N, 3) current positions
    tets : (E, 4)
    rest : (E, 3, 3) ``Dm^{-1}`` (polar) or the rest edge frame (large)
    polar : bool
    k0 : (E, 12, 12) rest-frame element stiffness
    x_rest : (N, 3) rest positions
    slots : (E, 144) CSR data position of each element entry, -1 for fixed DOFs
    nnz : int
    want_matrix : bool
    project : bool
        Tangent ``P^T R K0 R^T P`` with ``P`` the projector off the element's
        infinitesimal rigid motions at ``x`` (as in element-independent
        corotational formulations) instead of ``R K0 R^T``.

    Returns
    -------
    force : (3N,)
    data : (nnz,)  (zeros if not ``want_matrix``)
    ok : bool  (False if an element has a non-positive determinant)
    """
    n_el = tets.shape[0]
    force = np.zeros(x.shape[0] * 3)
    data = np.zeros(nnz if want_matrix else 1)
    ok = True
    ds = np.empty((3, 3))
    f = np.empty((3, 3))
    r = np.empty((3, 3))
    local = np.empty(12)
    fl = np.empty(12)
    rk = np.empty((3, 3))
    ke = np.empty((12, 12))
    rot = np.empty((12, 3))
    jac = np.empty((3, 3))
    jinv = np.empty((3, 3))
    y = np.empty((12, 3))
    w = np.empty((12, 3))
    z = np.empty((3, 3))
    wz = np.empty((12, 3))
    for e in range(n_el):
        n0, n1, n2, n3 = tets[e, 0], tets[e, 1], tets[e, 2], tets[e, 3]
        for i in range(3):
            ds[i, 0] = x[n1, i] - x[n0, i]
            ds[i, 1] = x[n2, i] - x[n0, i]
            ds[i, 2] = x[n3, i] - x[n0, i]
        if polar:
            for i in range(3):
                for j in range(3):
                    f[i, j] = ds[i, 0] * rest[e, 0, j] + ds[i, 1] * rest[e, 1, j] + ds[i, 2] * rest[e, 2, j]
            if not polar_rotation(f, r):
                ok = False
                continue
        else:
            # current edge frame (columns e1, e2, e3) times the rest frame transposed
            a0, a1, a2 = ds[0, 0], ds[1, 0], ds[2, 0]
            b0, b1, b2 = ds[0, 1], ds[1, 1], ds[2, 1]
            na = (a0 * a0 + a1 * a1 + a2 * a2) ** 0.5
            e10, e11, e12 = a0 / na, a1 / na, a2 / na
            c0, c1, c2 = a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0
            nc = (c0 * c0 + c1 * c1 + c2 * c2) ** 0.5
            e30, e31, e32 = c0 / nc, c1 / nc, c2 / nc
            e20, e21, e22 = e31 * e12 - e32 * e11, e32 * e10 - e30 * e12, e30 * e11 - e31 * e10
            fr = ((e10, e20, e30), (e11, e21, e31), (e12, e22, e32))
            for i in range(3):
                for j in range(3):
                    r[i, j] = fr[i][0] * rest[e, j, 0] + fr[i][1] * rest[e, j, 1] + fr[i][2] * rest[e, j, 2]
        # local displacement R^T x - X
        for a in range(4):
            na_ = tets[e, a]
            for i in range(3):
                s = 0.0
                for j in range(3):
                    s += r[j, i] * x[na_, j]
                local[3 * a + i] = s - x_rest[na_, i]
        for i in range(12):
            s = 0.0
            for j in range(12):
                s += k0[e, i, j] * local[j]
            fl[i] = -s
        for a in range(4):
            na_ = tets[e, a]
            for i in range(3):
                force[3 * na_ + i] += r[i, 0] * fl[3 * a] + r[i, 1] * fl[3 * a + 1] + r[i, 2] * fl[3 * a + 2]
        if want_matrix:
            for a in range(4):
                for b in range(4):
                    # rk = R K0_ab, ke_ab = R K0_ab R^T
                    for i in range(3):
                        for j in range(3):
                            rk[i, j] = (r[i, 0] * k0[e, 3 * a, 3 * b + j] + r[i, 1] * k0[e, 3 * a + 1, 3 * b + j]
                                        + r[i, 2] * k0[e, 3 * a + 2, 3 * b + j])
                    for i in range(3):
                        for j in range(3):
                            ke[3 * a + i, 3 * b + j] = rk[i, 0] * r[j, 0] + rk[i, 1] * r[j, 1] + rk[i, 2] * r[j, 2]
            if project:
                _project_rigid(x, tets[e], ke, rot, jac, jinv, y, w, z, wz)
            for a in range(4):
                for b in range(4):
                    for i in range(3):
                        for j in range(3):
                            slot = slots[e, (3 * a + i) * 12 + 3 * b + j]
                            if slot >= 0:
                                data[slot] += ke[3 * a + i, 3 * b + j]
    return force, data, ok


@njit(cache=True)
def polar_rotations(fs):
    """Rotation factors (N, 3, 3) of matrices ``fs`` (N, 3, 3); identity where det <= 0."""
    out = np.empty_like(fs)
    r = np.empty((3, 3))
    for i in range(fs.shape[0]):
        if polar_rotation(fs[i], r):
            out[i] = r
        else:
            out[i] = np.eye(3)
    return out
