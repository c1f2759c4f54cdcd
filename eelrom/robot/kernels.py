"""Compiled (numba) element loop: rotations, corotational forces and the tangent in one pass.

:func:`corotational_pass` does per element what :mod:`eelrom.robot.fem` does with
numpy (and is tested against it): the rotation ``R`` ('polar' by scaled Newton
iteration on the deformation gradient, or SOFA's 'large' edge frame), the force
``-R K0 (R^T x_e - X_e)``, and ``R K0 R^T`` summed straight into the CSR data of
the fixed pattern. ``K0`` is never stored: for isotropic linear tetrahedra both
products follow from the shape-function gradients and the Lame parameters
(stress times gradient; ``R K0_ab R^T`` from the rotated gradients), which keeps
the pass to about 100 bytes of element data instead of K0's 1,152.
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


@njit(cache=True, inline="always")
def polar_rotation(f, r, inv):
    """Rotation factor of the 3x3 matrix ``f`` (det > 0) by scaled Newton iteration; writes ``r``
    (``inv`` is (3, 3) scratch)."""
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
        g = np.sqrt(np.sqrt(ni / nr))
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
def _project_rigid(x, tet, ke, rot, jac, jinv, z, y, w, v):
    """``ke <- P ke P`` in place, ``P = I - T T^T / 4 - Rot J^-1 Rot^T`` (rigid motions of the element at x).

    ``ke`` (12, 12) symmetric, annihilates translations (``ke T = 0``). With ``Y = ke Rot``,
    ``W = Rot J^-1``, ``Z = Rot^T Y`` (symmetric) and ``V = W Z / 2 - Y``:
    ``P ke P = ke - Y W^T - W Y^T + W Z W^T = ke + V W^T + W V^T``; only the upper
    triangle (j >= i) is updated. The result has zero net force and moment about the
    current configuration, so the implicit step and the stiffness-proportional damping
    conserve angular momentum. ``rot, y, w, v`` (12, 3) and ``jac, jinv, z`` (3, 3) are scratch,
    allocated once per pass.
    """
    c0 = 0.25 * (x[tet[0], 0] + x[tet[1], 0] + x[tet[2], 0] + x[tet[3], 0])
    c1 = 0.25 * (x[tet[0], 1] + x[tet[1], 1] + x[tet[2], 1] + x[tet[3], 1])
    c2 = 0.25 * (x[tet[0], 2] + x[tet[1], 2] + x[tet[2], 2] + x[tet[3], 2])
    # velocity of node a under spin omega: omega x d_a = Rot_a omega, Rot_a = -skew(d_a); J = Rot^T Rot
    j00 = j11 = j22 = j01 = j02 = j12 = 0.0
    for a in range(4):
        d0, d1, d2 = x[tet[a], 0] - c0, x[tet[a], 1] - c1, x[tet[a], 2] - c2
        rot[3 * a, 0], rot[3 * a, 1], rot[3 * a, 2] = 0.0, d2, -d1
        rot[3 * a + 1, 0], rot[3 * a + 1, 1], rot[3 * a + 1, 2] = -d2, 0.0, d0
        rot[3 * a + 2, 0], rot[3 * a + 2, 1], rot[3 * a + 2, 2] = d1, -d0, 0.0
        j00 += d1 * d1 + d2 * d2
        j11 += d0 * d0 + d2 * d2
        j22 += d0 * d0 + d1 * d1
        j01 -= d0 * d1
        j02 -= d0 * d2
        j12 -= d1 * d2
    jac[0, 0], jac[0, 1], jac[0, 2] = j00, j01, j02
    jac[1, 0], jac[1, 1], jac[1, 2] = j01, j11, j12
    jac[2, 0], jac[2, 1], jac[2, 2] = j02, j12, j22
    _inv3(jac, jinv)
    for i in range(12):  # Y = ke Rot, using Rot's zeros
        y0 = y1 = y2 = 0.0
        for a in range(4):
            k0_, k1_, k2_ = ke[i, 3 * a], ke[i, 3 * a + 1], ke[i, 3 * a + 2]
            y0 += k1_ * rot[3 * a + 1, 0] + k2_ * rot[3 * a + 2, 0]
            y1 += k0_ * rot[3 * a, 1] + k2_ * rot[3 * a + 2, 1]
            y2 += k0_ * rot[3 * a, 2] + k1_ * rot[3 * a + 1, 2]
        y[i, 0], y[i, 1], y[i, 2] = y0, y1, y2
        for j in range(3):
            w[i, j] = rot[i, 0] * jinv[0, j] + rot[i, 1] * jinv[1, j] + rot[i, 2] * jinv[2, j]
    for i in range(3):
        for j in range(3):
            t = 0.0
            for k in range(12):
                t += rot[k, i] * y[k, j]
            z[i, j] = t
    for i in range(12):
        for j in range(3):
            v[i, j] = 0.5 * (w[i, 0] * z[0, j] + w[i, 1] * z[1, j] + w[i, 2] * z[2, j]) - y[i, j]
    for i in range(12):
        for j in range(i, 12):
            ke[i, j] += (v[i, 0] * w[j, 0] + v[i, 1] * w[j, 1] + v[i, 2] * w[j, 2]
                         + w[i, 0] * v[j, 0] + w[i, 1] * v[j, 1] + w[i, 2] * v[j, 2])


@njit(cache=True, inline="always")
def _element(e, x, tets, rest, polar, grads, lam_v, mu_v, x_rest, slots, want_matrix, project, force, data,
             ds, f, r, rg, ke, rot, jac, jinv, z, y, w, v):
    """Element ``e``'s force into ``force`` and (if ``want_matrix``) its tangent into ``data``;
    False if its deformation gradient has det <= 0. ``rg`` is (4, 3) scratch, the rest (3, 3),
    (12, 12) and (12, 3)."""
    n0, n1, n2, n3 = tets[e, 0], tets[e, 1], tets[e, 2], tets[e, 3]
    for i in range(3):
        ds[i, 0] = x[n1, i] - x[n0, i]
        ds[i, 1] = x[n2, i] - x[n0, i]
        ds[i, 2] = x[n3, i] - x[n0, i]
    if polar:
        for i in range(3):
            for j in range(3):
                f[i, j] = ds[i, 0] * rest[e, 0, j] + ds[i, 1] * rest[e, 1, j] + ds[i, 2] * rest[e, 2, j]
        if not polar_rotation(f, r, jinv):
            return False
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
    # local displacement u_a = R^T x_a - X_a, its gradient H = sum_a u_a g_a^T
    h00 = h01 = h02 = h10 = h11 = h12 = h20 = h21 = h22 = 0.0
    for a in range(4):
        na_ = tets[e, a]
        u0 = r[0, 0] * x[na_, 0] + r[1, 0] * x[na_, 1] + r[2, 0] * x[na_, 2] - x_rest[na_, 0]
        u1 = r[0, 1] * x[na_, 0] + r[1, 1] * x[na_, 1] + r[2, 1] * x[na_, 2] - x_rest[na_, 1]
        u2 = r[0, 2] * x[na_, 0] + r[1, 2] * x[na_, 1] + r[2, 2] * x[na_, 2] - x_rest[na_, 2]
        g0, g1, g2 = grads[e, a, 0], grads[e, a, 1], grads[e, a, 2]
        h00 += u0 * g0
        h01 += u0 * g1
        h02 += u0 * g2
        h10 += u1 * g0
        h11 += u1 * g1
        h12 += u1 * g2
        h20 += u2 * g0
        h21 += u2 * g1
        h22 += u2 * g2
    # V sigma = lam V tr(H) I + mu V (H + H^T); local force on node a: -V sigma g_a, rotated by R
    lv, mv = lam_v[e], mu_v[e]
    tr = lv * (h00 + h11 + h22)
    s00, s11, s22 = tr + 2 * mv * h00, tr + 2 * mv * h11, tr + 2 * mv * h22
    s01, s02, s12 = mv * (h01 + h10), mv * (h02 + h20), mv * (h12 + h21)
    for a in range(4):
        na_ = tets[e, a]
        g0, g1, g2 = grads[e, a, 0], grads[e, a, 1], grads[e, a, 2]
        f0 = -(s00 * g0 + s01 * g1 + s02 * g2)
        f1 = -(s01 * g0 + s11 * g1 + s12 * g2)
        f2 = -(s02 * g0 + s12 * g1 + s22 * g2)
        for i in range(3):
            force[3 * na_ + i] += r[i, 0] * f0 + r[i, 1] * f1 + r[i, 2] * f2
        # rotated gradient R g_a, for the tangent
        for i in range(3):
            rg[a, i] = r[i, 0] * g0 + r[i, 1] * g1 + r[i, 2] * g2
    if want_matrix:
        # R K0_ab R^T = lam V (R g_a)(R g_b)^T + mu V (R g_b)(R g_a)^T + mu V (g_a . g_b) I (isotropic K0);
        # symmetric: upper blocks (b >= a) only, the lower ones are mirrored for the projection
        for a in range(4):
            for b in range(a, 4):
                dot = mv * (rg[a, 0] * rg[b, 0] + rg[a, 1] * rg[b, 1] + rg[a, 2] * rg[b, 2])
                for i in range(3):
                    for j in range(3):
                        ke[3 * a + i, 3 * b + j] = lv * rg[a, i] * rg[b, j] + mv * rg[b, i] * rg[a, j]
                    ke[3 * a + i, 3 * b + i] += dot
        if project:
            for i in range(12):
                for j in range(i):
                    ke[i, j] = ke[j, i]
            _project_rigid(x, tets[e], ke, rot, jac, jinv, z, y, w, v)
        for i in range(12):  # upper triangle into both (i, j) and (j, i)
            row = i * 12
            for j in range(i, 12):
                val = ke[i, j]
                slot = slots[e, row + j]
                if slot >= 0:
                    data[slot] += val
                    if j > i:
                        data[slots[e, j * 12 + i]] += val
    return True


@njit(cache=True)
def corotational_pass(x, tets, rest, polar, grads, lam_v, mu_v, x_rest, slots, nnz, want_matrix, project):
    """Forces (3N,) and tangent CSR data (nnz,) at positions ``x`` (N, 3).

    Parameters
    ----------
    x : (N, 3) current positions
    tets : (E, 4)
    rest : (E, 3, 3) ``Dm^{-1}`` (polar) or the rest edge frame (large)
    polar : bool
    grads : (E, 4, 3) rest gradients of the shape functions
    lam_v, mu_v : (E,) Lame parameters times element volume (isotropic rest stiffness K0)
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
    force = np.zeros(x.shape[0] * 3)
    data = np.zeros(nnz if want_matrix else 1)
    ok = True
    ds, f, r = np.empty((3, 3)), np.empty((3, 3)), np.empty((3, 3))
    jac, jinv, z = np.empty((3, 3)), np.empty((3, 3)), np.empty((3, 3))
    rg, ke = np.empty((4, 3)), np.empty((12, 12))
    rot, y, w, v = np.empty((12, 3)), np.empty((12, 3)), np.empty((12, 3)), np.empty((12, 3))
    for e in range(tets.shape[0]):
        if not _element(e, x, tets, rest, polar, grads, lam_v, mu_v, x_rest, slots, want_matrix, project, force,
                        data, ds, f, r, rg, ke, rot, jac, jinv, z, y, w, v):
            ok = False
    return force, data, ok


@njit(cache=True)
def polar_rotations(fs):
    """Rotation factors (N, 3, 3) of matrices ``fs`` (N, 3, 3); identity where det <= 0."""
    out = np.empty_like(fs)
    r, inv = np.empty((3, 3)), np.empty((3, 3))
    for i in range(fs.shape[0]):
        if polar_rotation(fs[i], r, inv):
            out[i] = r
        else:
            out[i] = np.eye(3)
    return out


@njit(cache=True)
def nodal_rotations(x, tets, dm_inv, volumes, n_nodes):
    """Rotations (N, 3, 3): polar factor of each node's volume-weighted mean deformation gradient.

    ``x`` (N, 3), ``tets`` (E, 4), ``dm_inv`` (E, 3, 3) inverse rest edge matrices, ``volumes`` (E,).
    Identity where the mean gradient has det <= 0.
    """
    fn = np.zeros((n_nodes, 3, 3))
    ds = np.empty((3, 3))
    for e in range(tets.shape[0]):
        n0 = tets[e, 0]
        for i in range(3):
            for c in range(3):
                ds[i, c] = x[tets[e, c + 1], i] - x[n0, i]
        for i in range(3):
            for j in range(3):
                fij = volumes[e] * (ds[i, 0] * dm_inv[e, 0, j] + ds[i, 1] * dm_inv[e, 1, j]
                                    + ds[i, 2] * dm_inv[e, 2, j])
                for a in range(4):
                    fn[tets[e, a], i, j] += fij
    return polar_rotations(fn)


@njit(cache=True)
def min_volume_ratio(x, tets, volumes):
    """Smallest current-to-rest volume ratio over the elements; ``x`` (N, 3), ``tets`` (E, 4), ``volumes`` (E,)."""
    out = np.inf
    for e in range(tets.shape[0]):
        n0, n1, n2, n3 = tets[e, 0], tets[e, 1], tets[e, 2], tets[e, 3]
        a0, a1, a2 = x[n1, 0] - x[n0, 0], x[n1, 1] - x[n0, 1], x[n1, 2] - x[n0, 2]
        b0, b1, b2 = x[n2, 0] - x[n0, 0], x[n2, 1] - x[n0, 1], x[n2, 2] - x[n0, 2]
        c0, c1, c2 = x[n3, 0] - x[n0, 0], x[n3, 1] - x[n0, 1], x[n3, 2] - x[n0, 2]
        v = (a0 * (b1 * c2 - b2 * c1) + a1 * (b2 * c0 - b0 * c2) + a2 * (b0 * c1 - b1 * c0)) / 6.0
        r = v / volumes[e]
        if not r >= out:  # also catches NaN
            out = r
            if not r > 0.0:
                return r
    return out
