"""Corotational linear-tetrahedron elasticity: element kernels and sparse assembly.

Each element keeps its rest-frame linear stiffness ``K0`` (12 x 12). At a
configuration ``x`` it gets a rotation ``R`` (SOFA's 'large' edge frame, or the
polar factor of the deformation gradient) and contributes

    f_e = -R K0 (R^T x_e - X_e),      K_e = R K0 R^T

(``R`` acting blockwise on the four nodes). ``K_e`` is the usual corotational
tangent without the rotation-derivative term, as in SOFA's
TetrahedronFEMForceField. Global vectors are node-major: ``[x0, y0, z0, x1, ...]``.

The model evaluates forces and tangents with the compiled element loop of
:mod:`eelrom.fem.kernels`; the numpy functions of this module (:func:`rotations`,
:func:`block_rotate`, :func:`reference_force`) are the readable reference it is
tested against.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp

from ..errors import InvalidArgument


def shape_gradients(nodes: np.ndarray, tets: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Gradients of the barycentric shape functions in the rest configuration.

    Returns
    -------
    grads : (E, 4, 3)
    volumes : (E,)
    """
    p = nodes[tets]
    dm = np.stack([p[:, 1] - p[:, 0], p[:, 2] - p[:, 0], p[:, 3] - p[:, 0]], axis=2)  # (E,3,3) columns = edges
    vol = np.linalg.det(dm) / 6.0
    inv = np.linalg.inv(dm)  # rows: gradients of N1..N3
    g = np.empty((len(tets), 4, 3))
    g[:, 1:] = inv
    g[:, 0] = -inv.sum(axis=1)
    return g, vol


def lame_parameters(young: np.ndarray, poisson: float | np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Lame parameters (lambda, mu), (E,) each, from Young's moduli (E,) and Poisson ratios.

    Returns
    -------
    lam, mu : (E,) ndarray
    """
    young = np.asarray(young, float)
    nu = np.broadcast_to(np.asarray(poisson, float), young.shape)
    return young * nu / ((1 + nu) * (1 - 2 * nu)), young / (2 * (1 + nu))


def isotropic_elasticity(young: np.ndarray, poisson: float | np.ndarray) -> np.ndarray:
    """Voigt elasticity matrices (E, 6, 6) for engineering shear strains.

    Returns
    -------
    (E, 6, 6) ndarray
    """
    lam, mu = lame_parameters(young, poisson)
    d = np.zeros((len(lam), 6, 6))
    d[:, :3, :3] = lam[:, None, None]
    idx = np.arange(3)
    d[:, idx, idx] += 2 * mu[:, None]
    d[:, idx + 3, idx + 3] = mu[:, None]
    return d


def element_stiffness(grads: np.ndarray, volumes: np.ndarray, elasticity: np.ndarray) -> np.ndarray:
    """Linear element stiffness ``V B^T D B``, (E, 12, 12).

    Returns
    -------
    (E, 12, 12) ndarray
    """
    e = len(volumes)
    b = np.zeros((e, 6, 12))
    gx, gy, gz = grads[..., 0], grads[..., 1], grads[..., 2]
    b[:, 0, 0::3] = gx
    b[:, 1, 1::3] = gy
    b[:, 2, 2::3] = gz
    b[:, 3, 0::3] = gy
    b[:, 3, 1::3] = gx
    b[:, 4, 1::3] = gz
    b[:, 4, 2::3] = gy
    b[:, 5, 0::3] = gz
    b[:, 5, 2::3] = gx
    return volumes[:, None, None] * np.einsum("eki,ekl,elj->eij", b, elasticity, b, optimize=True)


def _frames(p: np.ndarray) -> np.ndarray:
    """Orthonormal edge frames (E, 3, 3), columns e1, e2, e3, from edges p1-p0 and p2-p0."""
    a = p[:, 1] - p[:, 0]
    b = p[:, 2] - p[:, 0]
    e1 = a / np.linalg.norm(a, axis=1, keepdims=True)
    e3 = np.cross(a, b)
    e3 /= np.linalg.norm(e3, axis=1, keepdims=True)
    e2 = np.cross(e3, e1)
    return np.stack([e1, e2, e3], axis=2)


def rotations(x: np.ndarray, rest_frames_or_dm_inv: np.ndarray, tets: np.ndarray, method: str) -> np.ndarray:
    """Per-element rotations (E, 3, 3) at the configuration ``x`` (N, 3).

    ``rest_frames_or_dm_inv`` is the rest edge frame ('large') or the inverse rest
    edge matrix ``Dm^{-1}`` ('polar'), as returned by :func:`rest_data`.

    Returns
    -------
    (E, 3, 3) ndarray
    """
    p = x[tets]
    if method == "large":
        return _frames(p) @ np.swapaxes(rest_frames_or_dm_inv, 1, 2)
    ds = np.stack([p[:, 1] - p[:, 0], p[:, 2] - p[:, 0], p[:, 3] - p[:, 0]], axis=2)
    f = ds @ rest_frames_or_dm_inv
    u, _, vt = np.linalg.svd(f)
    r = u @ vt
    neg = np.linalg.det(r) < 0
    if neg.any():
        u[neg, :, 2] *= -1
        r[neg] = u[neg] @ vt[neg]
    return r


def rest_data(nodes: np.ndarray, tets: np.ndarray, method: str) -> np.ndarray:
    """What :func:`rotations` needs of the rest configuration ``nodes`` (N, 3), by ``method``.

    Returns
    -------
    (E, 3, 3) ndarray
        The rest edge frames ('large') or the inverse rest edge matrices ``Dm^{-1}`` ('polar').
    """
    p = nodes[tets]
    if method == "large":
        return _frames(p)
    dm = np.stack([p[:, 1] - p[:, 0], p[:, 2] - p[:, 0], p[:, 3] - p[:, 0]], axis=2)
    return np.linalg.inv(dm)


def block_rotate(r: np.ndarray, k0: np.ndarray) -> np.ndarray:
    """``R K0 R^T`` with R block-diagonal over the 4 nodes: (E,3,3), (E,12,12) -> (E,12,12).

    Returns
    -------
    (E, 12, 12) ndarray
    """
    e = len(r)
    kt = k0.reshape(e, 4, 3, 4, 3).transpose(0, 1, 3, 2, 4)  # (E,4,4,3,3) node blocks
    out = r[:, None, None] @ kt @ np.swapaxes(r, 1, 2)[:, None, None]
    return out.transpose(0, 1, 3, 2, 4).reshape(e, 12, 12)


class Assembler:
    """Sums element matrices (E, 12, 12) into a fixed CSR pattern over the free DOFs.

    The pattern and the scatter map are built once; each assembly is one
    ``bincount``. Rows/columns of fixed DOFs are dropped. For the element pass,
    ``upper_slots`` (E, 78) holds the CSR position of each entry of an element
    matrix's upper triangle (row <= column, -1 for fixed DOFs) and :meth:`symmetrize`
    completes data summed there alone.
    """

    def __init__(self, tets: np.ndarray, n_dof: int, fixed_dofs: np.ndarray):
        edof = (3 * tets[:, :, None] + np.arange(3)).reshape(len(tets), 12)
        free = np.ones(n_dof, bool)
        free[np.asarray(fixed_dofs, int)] = False
        self.free = np.flatnonzero(free)
        newidx = -np.ones(n_dof, np.int64)
        newidx[self.free] = np.arange(len(self.free))
        le = newidx[edof]
        rows = np.repeat(le, 12, axis=1).ravel()
        cols = np.tile(le, (1, 12)).ravel()
        keep = (rows >= 0) & (cols >= 0)
        nf = len(self.free)
        key = rows[keep] * nf + cols[keep]
        uniq, inv = np.unique(key, return_inverse=True)
        self.keep = keep
        self.scatter = inv
        slots = -np.ones(len(tets) * 144, np.int32)  # (int32: half the bytes the element pass reads)
        slots[keep] = inv
        upper = np.array([12 * i + j for i in range(12) for j in range(i, 12)])
        self.upper_slots = np.ascontiguousarray(slots.reshape(len(tets), 144)[:, upper])
        self.nnz = len(uniq)
        r, c = np.divmod(uniq, nf)
        indptr = np.zeros(nf + 1, np.int64)
        np.add.at(indptr, r + 1, 1)
        self.indptr = np.cumsum(indptr)
        self.indices = c.astype(np.int32)
        self.n = nf
        diag_rows = np.repeat(np.arange(nf), np.diff(self.indptr))
        self.diagonal_slots = np.flatnonzero(diag_rows == self.indices)  # data positions of (i, i), in row order
        self.transpose = np.argsort(c * nf + r, kind="stable").astype(np.int32)  # data position of (j, i) of (i, j)

    def symmetrize(self, data: np.ndarray) -> np.ndarray:
        """In place: ``data`` (nnz,), summed into either (i, j) or (j, i) of each pair, becomes the symmetric matrix's.

        Returns
        -------
        (nnz,) ndarray
            ``data`` itself.
        """
        from .kernels import symmetrize

        symmetrize(data, self.transpose)
        return data

    def matrix(self, ke: np.ndarray) -> sp.csr_matrix:
        """The global matrix of the element matrices ``ke``.

        Returns
        -------
        (n, n) CSR matrix
            The element matrices ``ke`` (E, 12, 12) assembled over the free DOFs.
        """
        data = np.bincount(self.scatter, weights=ke.reshape(-1)[self.keep], minlength=self.nnz)
        return sp.csr_matrix((data, self.indices, self.indptr), shape=(self.n, self.n))


def _edge_matrices(x: np.ndarray, tets: np.ndarray) -> np.ndarray:
    """Edge matrices (E, 3, 3) with columns x1 - x0, x2 - x0, x3 - x0 of each element."""
    p = x[tets]
    return np.stack([p[:, 1] - p[:, 0], p[:, 2] - p[:, 0], p[:, 3] - p[:, 0]], axis=2)


class CorotationalModel:
    """Corotational linear elasticity on a tetrahedral mesh.

    Parameters
    ----------
    nodes : (N, 3) rest positions
    tets : (E, 4) positively oriented elements
    young : (E,) Young's modulus per element (kPa)
    poisson : float or (E,)
    mass : (N,) lumped nodal masses (kg)
    fixed_nodes : (F,) nodes with all three DOFs fixed
    rotation : 'polar' (default) or 'large'
    tangent : 'projected' (default: ``P^T R K0 R^T P``, P off each element's current rigid
        motions, so the tangent's forces carry no net moment) or 'corotational' (``R K0 R^T``)
    """

    def __init__(self, nodes, tets, young, poisson, mass, fixed_nodes, rotation: str = "polar",
                 tangent: str = "projected"):
        if tangent not in ("projected", "corotational"):
            raise InvalidArgument(f"tangent must be 'projected' or 'corotational', got {tangent!r}")
        self.tangent_kind = tangent
        self.nodes = np.asarray(nodes, float)
        self.tets = np.asarray(tets, np.int64)
        self.rotation = rotation
        self.n_nodes = len(self.nodes)
        self.n_dof = 3 * self.n_nodes
        grads, self.volumes = shape_gradients(self.nodes, self.tets)
        if (self.volumes <= 0).any():
            raise InvalidArgument("elements must be positively oriented with nonzero volume")
        self.grads = grads
        self.young = np.broadcast_to(np.asarray(young, float), self.volumes.shape)
        self.poisson = poisson
        lam, mu = lame_parameters(self.young, poisson)
        self.lam_v, self.mu_v = lam * self.volumes, mu * self.volumes  # what the element pass reads
        self.rest = rest_data(self.nodes, self.tets, rotation)
        self.mass = np.asarray(mass, float)
        self.fixed_nodes = np.asarray(fixed_nodes, np.int64)
        self.fixed_dofs = (3 * self.fixed_nodes[:, None] + np.arange(3)).ravel()
        self.assembler = Assembler(self.tets, self.n_dof, self.fixed_dofs)
        self.free = self.assembler.free
        self.mass_dof = np.repeat(self.mass, 3)
        self.dm_inv = np.linalg.inv(_edge_matrices(self.nodes, self.tets))  # (E, 3, 3) rest edges, inverted

    def force_and_tangent(self, x: np.ndarray, want_matrix: bool = True,
                          threads: int = 1) -> tuple[np.ndarray, sp.csr_matrix | None]:
        """Elastic force (3N,) and corotational stiffness over the free DOFs at ``x`` (3N,).

        ``threads`` > 1 splits the element pass into that many ranges run in parallel
        (:func:`~eelrom.fem.kernels.corotational_pass_threads`); the sums then differ from
        one thread's at round-off.

        Returns
        -------
        force : (n,) ndarray
        tangent : (n, n) CSR matrix, or None when not ``want_matrix``
        """
        from .kernels import corotational_pass, corotational_pass_threads

        args = (x.reshape(-1, 3), self.tets, self.rest, self.rotation == "polar", self.grads, self.lam_v, self.mu_v,
                self.nodes, self.assembler.upper_slots, self.assembler.nnz, want_matrix,
                self.tangent_kind == "projected")
        if threads > 1:
            f, data, ok = corotational_pass_threads(*args, threads)
        else:
            f, data, ok = corotational_pass(*args)
        if not ok:
            f[:] = np.nan  # an element inverted: the caller's finiteness check reports it
        if not want_matrix:
            return f, None
        a = self.assembler
        return f, sp.csr_matrix((a.symmetrize(data), a.indices, a.indptr), shape=(a.n, a.n))

    def nodal_rotations(self, x: np.ndarray) -> np.ndarray:
        """Rotation (N, 3, 3) of each node's neighbourhood: polar factor of the volume-weighted
        mean deformation gradient of the elements around it.

        Returns
        -------
        (N, 3, 3) ndarray
        """
        from .kernels import nodal_rotations

        return nodal_rotations(x.reshape(-1, 3), self.tets, self.dm_inv, self.volumes, self.n_nodes)

    @property
    def k0(self) -> np.ndarray:
        """Rest-frame element stiffness ``V B^T D B`` (E, 12, 12), for the numpy reference (the kernel never stores it)."""
        return element_stiffness(self.grads, self.volumes, isotropic_elasticity(self.young, self.poisson))

    def internal_force(self, x: np.ndarray) -> np.ndarray:
        """The elastic force alone (:meth:`force_and_tangent` without the matrix).

        Returns
        -------
        (n,) ndarray
            The elastic force at ``x`` (3N,) over the free DOFs.
        """
        return self.force_and_tangent(x, want_matrix=False)[0]

    def tangent(self, x: np.ndarray) -> sp.csr_matrix:
        """The tangent alone (:meth:`force_and_tangent`).

        Returns
        -------
        (n, n) CSR matrix
            The corotational stiffness at ``x`` (3N,).
        """
        return self.force_and_tangent(x)[1]

    def min_volume_ratio(self, x: np.ndarray) -> float:
        """Smallest current-to-rest element volume ratio at ``x`` (3N,) (<= 0: an element inverted).

        Returns
        -------
        float
        """
        from .kernels import min_volume_ratio

        return float(min_volume_ratio(x.reshape(-1, 3), self.tets, self.volumes))


def reference_force(model: CorotationalModel, x: np.ndarray) -> tuple[np.ndarray, sp.csr_matrix]:
    """The same force and tangent as :meth:`CorotationalModel.force_and_tangent`, in batched numpy.

    Returns
    -------
    force : (n,) ndarray
    tangent : (n, n) CSR matrix
    """
    xn = x.reshape(-1, 3)
    r = rotations(xn, model.rest, model.tets, model.rotation)
    local = np.einsum("eji,eaj->eai", r, xn[model.tets]) - model.nodes[model.tets]  # R^T x - X
    k0 = model.k0
    fl = -np.einsum("eij,ej->ei", k0, local.reshape(len(model.tets), 12)).reshape(-1, 4, 3)
    fe = np.einsum("eij,eaj->eai", r, fl)
    edof = (3 * model.tets[:, :, None] + np.arange(3)).ravel()
    f = np.bincount(edof, weights=fe.ravel(), minlength=model.n_dof)
    ke = block_rotate(r, k0)
    if model.tangent_kind == "projected":
        q = rigid_modes(xn[model.tets])
        proj = np.eye(12) - q @ np.swapaxes(q, 1, 2)
        ke = proj @ ke @ proj
    return f, model.assembler.matrix(ke)


def rigid_modes(xe: np.ndarray) -> np.ndarray:
    """Orthonormal infinitesimal rigid motions (E, 12, 6) of elements at positions ``xe`` (E, 4, 3).

    Returns
    -------
    (E, 12, 6) ndarray
    """
    d = xe - xe.mean(axis=1, keepdims=True)
    e = len(xe)
    q = np.zeros((e, 4, 3, 6))
    q[:, :, [0, 1, 2], [0, 1, 2]] = 1.0
    for k in range(3):  # spin about axis k: omega_k e_k x d
        axis = np.zeros(3)
        axis[k] = 1.0
        q[:, :, :, 3 + k] = np.cross(axis, d)
    return np.linalg.qr(q.reshape(e, 12, 6))[0]
