"""Compiled (numba) element loop: rotations, corotational forces and the tangent in one pass.

:func:`corotational_pass` does per element what :mod:`eelrom.fem.model` does with
numpy (and is tested against it): the rotation ``R`` ('polar': the rotation factor
of the deformation gradient, or SOFA's 'large' edge frame), the force
``-R K0 (R^T x_e - X_e)``, and ``R K0 R^T`` summed straight into the CSR data of
the fixed pattern. ``K0`` is never stored: for isotropic linear tetrahedra both
products follow from the shape-function gradients and the Lame parameters
(stress times gradient; ``R K0_ab R^T`` from the rotated gradients), which keeps
the pass to about 100 bytes of element data instead of K0's 1,152.

Elements go through in blocks of :data:`B`: each quantity is a row of a (n, B)
scratch array and every formula a loop over the block's lanes, which the compiler
turns into vector instructions. Element by element, the pass would be bound by the
latency of dependent arithmetic (the polar iteration above all); independent lanes
fill the pipelines. Each element adds only its matrix's upper triangle (78 entries,
no mirrored writes), and :meth:`Assembler.symmetrize` completes the pattern.
:func:`corotational_pass_threads` runs the same pass over contiguous element ranges
on numba's threads, each range summing into arrays of its own.
``benchmarks/bench_fom.py`` prints the pass's time per mesh (projected and plain
corotational tangent, forces alone) beside numpy's batched reference.
"""

from __future__ import annotations

import numpy as np
from numba import njit, prange

#: elements per block: the lanes the compiled pass vectorizes over (``benchmarks/bench_fom.py``
#: times the pass)
B = 32

#: local (row, column) pairs of the element matrix's upper triangle, row <= column (78)
_ROW = np.array([i for i in range(12) for j in range(i, 12)], dtype=np.int64)
_COL = np.array([j for i in range(12) for j in range(i, 12)], dtype=np.int64)


@njit(cache=True, inline="always")
def _polar_block(r, c, dist):
    """In place, each lane of ``r`` (9, B) (a row-major 3x3 matrix with det > 0) becomes its rotation factor.

    Lanes near a rotation (``|X^T X - I|_F^2 < 1/4``: every strain of a working robot) take
    the inverse-free Newton-Schulz step ``X <- X (3 I - X^T X) / 2``, quadratically convergent
    there; otherwise the whole block takes a scaled Newton step ``X <- (g X + X^-T / g) / 2``,
    which converges from any nonsingular start. ``c`` (6, B) and ``dist`` (B,) are scratch.
    """
    for _ in range(80):
        for k in range(B):  # C = X^T X and its distance from I
            x00, x01, x02, x10, x11, x12, x20, x21, x22 = (r[0, k], r[1, k], r[2, k], r[3, k], r[4, k], r[5, k],
                                                           r[6, k], r[7, k], r[8, k])
            c00 = x00 * x00 + x10 * x10 + x20 * x20
            c11 = x01 * x01 + x11 * x11 + x21 * x21
            c22 = x02 * x02 + x12 * x12 + x22 * x22
            c01 = x00 * x01 + x10 * x11 + x20 * x21
            c02 = x00 * x02 + x10 * x12 + x20 * x22
            c12 = x01 * x02 + x11 * x12 + x21 * x22
            c[0, k], c[1, k], c[2, k], c[3, k], c[4, k], c[5, k] = c00, c11, c22, c01, c02, c12
            dist[k] = (c00 - 1) ** 2 + (c11 - 1) ** 2 + (c22 - 1) ** 2 + 2 * (c01 * c01 + c02 * c02 + c12 * c12)
        worst = 0.0
        for k in range(B):
            worst = max(worst, dist[k])
        if worst < 1e-28:
            return
        if worst < 0.25:
            for k in range(B):
                m00, m11, m22 = 1.5 - 0.5 * c[0, k], 1.5 - 0.5 * c[1, k], 1.5 - 0.5 * c[2, k]
                m01, m02, m12 = -0.5 * c[3, k], -0.5 * c[4, k], -0.5 * c[5, k]
                for i in range(3):
                    x0, x1, x2 = r[3 * i, k], r[3 * i + 1, k], r[3 * i + 2, k]
                    r[3 * i, k] = x0 * m00 + x1 * m01 + x2 * m02
                    r[3 * i + 1, k] = x0 * m01 + x1 * m11 + x2 * m12
                    r[3 * i + 2, k] = x0 * m02 + x1 * m12 + x2 * m22
        else:
            for k in range(B):
                x00, x01, x02, x10, x11, x12, x20, x21, x22 = (r[0, k], r[1, k], r[2, k], r[3, k], r[4, k],
                                                               r[5, k], r[6, k], r[7, k], r[8, k])
                # X^-T = cofactor matrix / det
                a00, a01, a02 = x11 * x22 - x12 * x21, x12 * x20 - x10 * x22, x10 * x21 - x11 * x20
                a10, a11, a12 = x02 * x21 - x01 * x22, x00 * x22 - x02 * x20, x01 * x20 - x00 * x21
                a20, a21, a22 = x01 * x12 - x02 * x11, x02 * x10 - x00 * x12, x00 * x11 - x01 * x10
                inv_det = 1.0 / (x00 * a00 + x01 * a01 + x02 * a02)
                nr = x00 * x00 + x01 * x01 + x02 * x02 + x10 * x10 + x11 * x11 + x12 * x12 + x20 * x20 + x21 * x21 \
                    + x22 * x22
                ni = (a00 * a00 + a01 * a01 + a02 * a02 + a10 * a10 + a11 * a11 + a12 * a12 + a20 * a20
                      + a21 * a21 + a22 * a22) * inv_det * inv_det
                g = np.sqrt(np.sqrt(ni / nr))
                h = 0.5 * inv_det / g
                g *= 0.5
                r[0, k], r[1, k], r[2, k] = g * x00 + h * a00, g * x01 + h * a01, g * x02 + h * a02
                r[3, k], r[4, k], r[5, k] = g * x10 + h * a10, g * x11 + h * a11, g * x12 + h * a12
                r[6, k], r[7, k], r[8, k] = g * x20 + h * a20, g * x21 + h * a21, g * x22 + h * a22


@njit(cache=True, inline="always")
def _det_lane(r, k):
    return (r[0, k] * (r[4, k] * r[8, k] - r[5, k] * r[7, k]) - r[1, k] * (r[3, k] * r[8, k] - r[5, k] * r[6, k])
            + r[2, k] * (r[3, k] * r[7, k] - r[4, k] * r[6, k]))


@njit(cache=True)
def polar_rotations(fs):
    """Rotation factors (N, 3, 3) of matrices ``fs`` (N, 3, 3); identity where det <= 0."""
    n = fs.shape[0]
    out = np.empty_like(fs)
    r, c, dist = np.empty((9, B)), np.empty((6, B)), np.empty(B)
    bad = np.zeros(B, dtype=np.bool_)
    for s0 in range(0, n, B):
        nb = min(B, n - s0)
        for k in range(B):
            s = s0 + min(k, nb - 1)
            for i in range(3):
                for j in range(3):
                    r[3 * i + j, k] = fs[s, i, j]
            bad[k] = not _det_lane(r, k) > 0.0
            if bad[k]:
                for t in range(9):
                    r[t, k] = 1.0 if t % 4 == 0 else 0.0
        _polar_block(r, c, dist)
        for k in range(nb):
            for i in range(3):
                for j in range(3):
                    out[s0 + k, i, j] = r[3 * i + j, k]
    return out


@njit(cache=True, inline="always")
def _edge_frames(xs, rest, e0, nb, r):
    """SOFA's 'large' rotation of each lane into ``r`` (9, B): current edge frame times the rest frame transposed."""
    for k in range(B):
        e = e0 + min(k, nb - 1)
        a0, a1, a2 = xs[3, k] - xs[0, k], xs[4, k] - xs[1, k], xs[5, k] - xs[2, k]
        b0, b1, b2 = xs[6, k] - xs[0, k], xs[7, k] - xs[1, k], xs[8, k] - xs[2, k]
        na = (a0 * a0 + a1 * a1 + a2 * a2) ** 0.5
        e10, e11, e12 = a0 / na, a1 / na, a2 / na
        c0, c1, c2 = a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0
        nc = (c0 * c0 + c1 * c1 + c2 * c2) ** 0.5
        e30, e31, e32 = c0 / nc, c1 / nc, c2 / nc
        e20, e21, e22 = e31 * e12 - e32 * e11, e32 * e10 - e30 * e12, e30 * e11 - e31 * e10
        for j in range(3):
            r[j, k] = e10 * rest[e, j, 0] + e20 * rest[e, j, 1] + e30 * rest[e, j, 2]
            r[3 + j, k] = e11 * rest[e, j, 0] + e21 * rest[e, j, 1] + e31 * rest[e, j, 2]
            r[6 + j, k] = e12 * rest[e, j, 0] + e22 * rest[e, j, 1] + e32 * rest[e, j, 2]


@njit(cache=True, inline="always")
def _rigid_terms(xs, rg, gg, lv, mv, d, jinv, gm, z, y, w, v):
    """``V, W`` (36, B: row ``3 i + m`` is entry (i, m) of the (12, 3) matrix) with
    ``P ke P = ke + V W^T + W V^T`` for ``ke = R K0 R^T``, in closed form.

    ``P = I - T T^T / 4 - Rot J^-1 Rot^T`` projects off the element's infinitesimal rigid
    motions at ``x``: node a moves by ``omega x d_a`` under spin omega, ``Rot_a = -[d_a]x``
    (``d_a`` from the centroid), ``J = Rot^T Rot``; ``ke`` annihilates translations. With
    ``Y = ke Rot``, ``W = Rot J^-1``, ``Z = Rot^T Y`` (symmetric) and ``V = W Z / 2 - Y``,
    ``P ke P = ke - Y W^T - W Y^T + W Z W^T = ke + V W^T + W V^T``. For the isotropic
    ``ke_ab = lam V rg_a rg_b^T + mu V rg_b rg_a^T + mu V (rg_a . rg_b) I`` (``rg = R g``) the
    block ``Y_a = lam V rg_a c^T + mu V (G [rg_a]x - [q_a]x)`` needs only
    ``c = sum_b d_b x rg_b`` (zero for the polar rotation), ``G = sum_b rg_b d_b^T`` and
    ``q_a = sum_b (rg_a . rg_b) d_b``, no 12 x 12 product. ``gg`` (16, B) holds ``rg_a . rg_b``
    at ``4 a + b``; ``d`` (12, B), ``jinv, gm, z`` (9, B) and ``y`` (36, B) are scratch.
    The result has zero net force and moment about the current configuration, so the
    implicit step and the stiffness-proportional damping conserve angular momentum.
    """
    for k in range(B):  # d_a, J^-1, c and G
        c0 = 0.25 * (xs[0, k] + xs[3, k] + xs[6, k] + xs[9, k])
        c1 = 0.25 * (xs[1, k] + xs[4, k] + xs[7, k] + xs[10, k])
        c2 = 0.25 * (xs[2, k] + xs[5, k] + xs[8, k] + xs[11, k])
        j00 = j11 = j22 = j01 = j02 = j12 = 0.0
        cv0 = cv1 = cv2 = 0.0
        g00 = g01 = g02 = g10 = g11 = g12 = g20 = g21 = g22 = 0.0
        for a in range(4):
            d0, d1, d2 = xs[3 * a, k] - c0, xs[3 * a + 1, k] - c1, xs[3 * a + 2, k] - c2
            d[3 * a, k], d[3 * a + 1, k], d[3 * a + 2, k] = d0, d1, d2
            j00 += d1 * d1 + d2 * d2
            j11 += d0 * d0 + d2 * d2
            j22 += d0 * d0 + d1 * d1
            j01 -= d0 * d1
            j02 -= d0 * d2
            j12 -= d1 * d2
            r0, r1, r2 = rg[3 * a, k], rg[3 * a + 1, k], rg[3 * a + 2, k]
            cv0 += d1 * r2 - d2 * r1
            cv1 += d2 * r0 - d0 * r2
            cv2 += d0 * r1 - d1 * r0
            g00 += r0 * d0
            g01 += r0 * d1
            g02 += r0 * d2
            g10 += r1 * d0
            g11 += r1 * d1
            g12 += r1 * d2
            g20 += r2 * d0
            g21 += r2 * d1
            g22 += r2 * d2
        i00, i01, i02 = j11 * j22 - j12 * j12, j02 * j12 - j01 * j22, j01 * j12 - j02 * j11
        inv_det = 1.0 / (j00 * i00 + j01 * i01 + j02 * i02)
        jinv[0, k], jinv[1, k], jinv[2, k] = i00 * inv_det, i01 * inv_det, i02 * inv_det
        jinv[3, k], jinv[4, k] = i01 * inv_det, (j00 * j22 - j02 * j02) * inv_det
        jinv[5, k] = (j01 * j02 - j00 * j12) * inv_det
        jinv[6, k], jinv[7, k], jinv[8, k] = i02 * inv_det, jinv[5, k], (j00 * j11 - j01 * j01) * inv_det
        gm[0, k], gm[1, k], gm[2, k] = g00, g01, g02
        gm[3, k], gm[4, k], gm[5, k] = g10, g11, g12
        gm[6, k], gm[7, k], gm[8, k] = g20, g21, g22
        for a in range(4):  # Y_a = lv rg_a c^T + mv (G [rg_a]x - [q_a]x)
            q0 = q1 = q2 = 0.0
            for b in range(4):
                t = gg[4 * a + b, k]
                q0 += t * d[3 * b, k]
                q1 += t * d[3 * b + 1, k]
                q2 += t * d[3 * b + 2, k]
            r0, r1, r2 = rg[3 * a, k], rg[3 * a + 1, k], rg[3 * a + 2, k]
            lk, mk = lv[k], mv[k]
            for i in range(3):
                li = lk * rg[3 * a + i, k]
                row = 9 * a + 3 * i
                y[row, k] = li * cv0 + mk * (gm[3 * i + 1, k] * r2 - gm[3 * i + 2, k] * r1)
                y[row + 1, k] = li * cv1 + mk * (gm[3 * i + 2, k] * r0 - gm[3 * i, k] * r2)
                y[row + 2, k] = li * cv2 + mk * (gm[3 * i, k] * r1 - gm[3 * i + 1, k] * r0)
            y[9 * a + 1, k] += mk * q2
            y[9 * a + 2, k] -= mk * q1
            y[9 * a + 3, k] -= mk * q2
            y[9 * a + 5, k] += mk * q0
            y[9 * a + 6, k] += mk * q1
            y[9 * a + 7, k] -= mk * q0
    for k in range(B):  # Z = sum_a [d_a]x Y_a, W_a = -[d_a]x J^-1, V = W Z / 2 - Y
        for t in range(9):
            z[t, k] = 0.0
        for a in range(4):
            d0, d1, d2 = d[3 * a, k], d[3 * a + 1, k], d[3 * a + 2, k]
            for j in range(3):
                y0, y1, y2 = y[9 * a + j, k], y[9 * a + 3 + j, k], y[9 * a + 6 + j, k]
                z[j, k] += d1 * y2 - d2 * y1
                z[3 + j, k] += d2 * y0 - d0 * y2
                z[6 + j, k] += d0 * y1 - d1 * y0
                w[9 * a + j, k] = d2 * jinv[3 + j, k] - d1 * jinv[6 + j, k]
                w[9 * a + 3 + j, k] = d0 * jinv[6 + j, k] - d2 * jinv[j, k]
                w[9 * a + 6 + j, k] = d1 * jinv[j, k] - d0 * jinv[3 + j, k]
        for i in range(12):
            w0, w1, w2 = 0.5 * w[3 * i, k], 0.5 * w[3 * i + 1, k], 0.5 * w[3 * i + 2, k]
            for j in range(3):
                v[3 * i + j, k] = w0 * z[j, k] + w1 * z[3 + j, k] + w2 * z[6 + j, k] - y[3 * i + j, k]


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
    slots : (E, 78) CSR data position of each entry of the element matrix's upper triangle (local row <= column),
        -1 for fixed DOFs
    nnz : int
    want_matrix : bool
    project : bool
        Tangent ``P^T R K0 R^T P`` with ``P`` the projector off the element's
        infinitesimal rigid motions at ``x`` (as in element-independent
        corotational formulations) instead of ``R K0 R^T``.

    Returns
    -------
    force : (3N,)
    data : (nnz,)  each element entry summed into (i, j) or (j, i) (``Assembler.symmetrize`` completes it)
    ok : bool  (False if an element has a non-positive determinant; its force is then meaningless)
    """
    force = np.zeros(x.shape[0] * 3)
    data = np.zeros(nnz if want_matrix else 1)
    ok = _pass_range(x, tets, rest, polar, grads, lam_v, mu_v, x_rest, slots, want_matrix, project,
                     0, tets.shape[0], force, data)
    return force, data, ok


@njit(cache=True, parallel=True)
def corotational_pass_threads(x, tets, rest, polar, grads, lam_v, mu_v, x_rest, slots, nnz, want_matrix, project,
                              chunks):
    """:func:`corotational_pass` over ``chunks`` contiguous ranges of elements, one per thread.

    Each range sums into arrays of its own, added in range order afterwards, so the result
    depends on ``chunks`` (at round-off: the order of the sums) and not on the threads that ran.

    Returns
    -------
    force : (3N,)
    data : (nnz,)
    ok : bool
    """
    n_el, n_blocks = tets.shape[0], (tets.shape[0] + B - 1) // B
    forces = np.zeros((chunks, x.shape[0] * 3))
    datas = np.zeros((chunks, nnz if want_matrix else 1))
    oks = np.ones(chunks, dtype=np.bool_)
    for c in prange(chunks):
        lo, hi = min(B * (c * n_blocks // chunks), n_el), min(B * ((c + 1) * n_blocks // chunks), n_el)
        oks[c] = _pass_range(x, tets, rest, polar, grads, lam_v, mu_v, x_rest, slots, want_matrix, project,
                             lo, hi, forces[c], datas[c])
    force, data = forces[0], datas[0]
    for p in prange(data.shape[0]):
        for c in range(1, chunks):
            data[p] += datas[c, p]
    for p in prange(force.shape[0]):
        for c in range(1, chunks):
            force[p] += forces[c, p]
    return force, data, oks.all()


@njit(cache=True)
def _pass_range(x, tets, rest, polar, grads, lam_v, mu_v, x_rest, slots, want_matrix, project, e_lo, e_hi,
                force, data):
    """The pass over elements ``e_lo:e_hi``, summed into ``force`` (3N,) and ``data`` (nnz,); False if one inverted."""
    ok = True
    xs, xr, gs = np.empty((12, B)), np.empty((12, B)), np.empty((12, B))  # lane k: node a, axis i at 3 a + i
    r, c, dist = np.empty((9, B)), np.empty((6, B)), np.empty(B)
    lv, mv = np.empty(B), np.empty(B)
    fo, rg, gg = np.empty((12, B)), np.empty((12, B)), np.empty((16, B))
    d, jinv, gm, z = np.empty((12, B)), np.empty((9, B)), np.empty((9, B)), np.empty((9, B))
    y, w, v, kv = np.empty((36, B)), np.empty((36, B)), np.empty((36, B)), np.empty((78, B))
    for e0 in range(e_lo, e_hi, B):
        nb = min(B, e_hi - e0)  # lanes past the last element repeat it and are not summed
        for k in range(B):
            e = e0 + min(k, nb - 1)
            for a in range(4):
                n = tets[e, a]
                for i in range(3):
                    xs[3 * a + i, k] = x[n, i]
                    xr[3 * a + i, k] = x_rest[n, i]
                    gs[3 * a + i, k] = grads[e, a, i]
            lv[k], mv[k] = lam_v[e], mu_v[e]
        if polar:
            for k in range(B):  # deformation gradient F = Ds Dm^-1
                e = e0 + min(k, nb - 1)
                for i in range(3):
                    d0, d1, d2 = xs[3 + i, k] - xs[i, k], xs[6 + i, k] - xs[i, k], xs[9 + i, k] - xs[i, k]
                    for j in range(3):
                        r[3 * i + j, k] = d0 * rest[e, 0, j] + d1 * rest[e, 1, j] + d2 * rest[e, 2, j]
            for k in range(B):
                if not _det_lane(r, k) > 0.0:
                    ok = False  # inverted: any rotation will do, the caller discards the force
                    for t in range(9):
                        r[t, k] = 1.0 if t % 4 == 0 else 0.0
            _polar_block(r, c, dist)
        else:
            _edge_frames(xs, rest, e0, nb, r)
        for k in range(B):
            r00, r01, r02, r10, r11, r12, r20, r21, r22 = (r[0, k], r[1, k], r[2, k], r[3, k], r[4, k], r[5, k],
                                                           r[6, k], r[7, k], r[8, k])
            # local displacement u_a = R^T x_a - X_a, its gradient H = sum_a u_a g_a^T
            h00 = h01 = h02 = h10 = h11 = h12 = h20 = h21 = h22 = 0.0
            for a in range(4):
                x0, x1, x2 = xs[3 * a, k], xs[3 * a + 1, k], xs[3 * a + 2, k]
                u0 = r00 * x0 + r10 * x1 + r20 * x2 - xr[3 * a, k]
                u1 = r01 * x0 + r11 * x1 + r21 * x2 - xr[3 * a + 1, k]
                u2 = r02 * x0 + r12 * x1 + r22 * x2 - xr[3 * a + 2, k]
                g0, g1, g2 = gs[3 * a, k], gs[3 * a + 1, k], gs[3 * a + 2, k]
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
            lk, mk = lv[k], mv[k]
            tr = lk * (h00 + h11 + h22)
            s00, s11, s22 = tr + 2 * mk * h00, tr + 2 * mk * h11, tr + 2 * mk * h22
            s01, s02, s12 = mk * (h01 + h10), mk * (h02 + h20), mk * (h12 + h21)
            for a in range(4):
                g0, g1, g2 = gs[3 * a, k], gs[3 * a + 1, k], gs[3 * a + 2, k]
                f0 = -(s00 * g0 + s01 * g1 + s02 * g2)
                f1 = -(s01 * g0 + s11 * g1 + s12 * g2)
                f2 = -(s02 * g0 + s12 * g1 + s22 * g2)
                fo[3 * a, k] = r00 * f0 + r01 * f1 + r02 * f2
                fo[3 * a + 1, k] = r10 * f0 + r11 * f1 + r12 * f2
                fo[3 * a + 2, k] = r20 * f0 + r21 * f1 + r22 * f2
                rg[3 * a, k] = r00 * g0 + r01 * g1 + r02 * g2  # rotated gradient R g_a, for the tangent
                rg[3 * a + 1, k] = r10 * g0 + r11 * g1 + r12 * g2
                rg[3 * a + 2, k] = r20 * g0 + r21 * g1 + r22 * g2
        for k in range(nb):
            e = e0 + k
            for a in range(4):
                n = tets[e, a]
                for i in range(3):
                    force[3 * n + i] += fo[3 * a + i, k]
        if not want_matrix:
            continue
        # R K0_ab R^T = lam V (R g_a)(R g_b)^T + mu V (R g_b)(R g_a)^T + mu V (g_a . g_b) I (isotropic K0),
        # plus V_a W_b^T + W_a V_b^T if projected; symmetric: the upper entries only
        for a in range(4):
            for b in range(a, 4):
                for k in range(B):
                    gg[4 * a + b, k] = gg[4 * b + a, k] = (rg[3 * a, k] * rg[3 * b, k] + rg[3 * a + 1, k]
                                                          * rg[3 * b + 1, k] + rg[3 * a + 2, k] * rg[3 * b + 2, k])
        if project:
            _rigid_terms(xs, rg, gg, lv, mv, d, jinv, gm, z, y, w, v)
        for t in range(78):
            ri, cj = _ROW[t], _COL[t]
            a, i, b, j = ri // 3, ri % 3, cj // 3, cj % 3
            bi, aj, ab = 3 * b + i, 3 * a + j, 4 * a + b
            for k in range(B):
                val = lv[k] * rg[ri, k] * rg[cj, k] + mv[k] * rg[bi, k] * rg[aj, k]
                if i == j:
                    val += mv[k] * gg[ab, k]
                kv[t, k] = val
            if project:
                for k in range(B):
                    kv[t, k] += (v[3 * ri, k] * w[3 * cj, k] + v[3 * ri + 1, k] * w[3 * cj + 1, k]
                                 + v[3 * ri + 2, k] * w[3 * cj + 2, k] + w[3 * ri, k] * v[3 * cj, k]
                                 + w[3 * ri + 1, k] * v[3 * cj + 1, k] + w[3 * ri + 2, k] * v[3 * cj + 2, k])
        for k in range(nb):
            e = e0 + k
            for t in range(78):
                slot = slots[e, t]
                if slot >= 0:
                    data[slot] += kv[t, k]
    return ok


@njit(cache=True)
def symmetrize(data, transpose):
    """In place: ``data[p] = data[transpose[p]] = data[p] + data[transpose[p]]`` off the diagonal
    (``transpose`` (nnz,): the CSR position of (j, i) for (i, j); diagonal entries map to themselves)."""
    for p in range(data.shape[0]):
        t = transpose[p]
        if t > p:
            s = data[p] + data[t]
            data[p] = s
            data[t] = s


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
