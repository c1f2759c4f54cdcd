"""A stable ROM from an unstable fit: the spectrum projected into a disc, the input map refitted.

A fit whose state matrix has eigenvalues outside the unit circle predicts outputs that grow
without bound, and no MPC over a long horizon can be built on it. :func:`stabilize` keeps
the fitted eigenvectors and moves every eigenvalue of modulus above ``max_radius`` onto
that circle (``lambda -> max_radius lambda / |lambda|``, conjugate pairs alike, so ``A``
stays real), which is the nearest point of the disc to each eigenvalue. With ``A`` and
``C`` fixed the outputs are linear in ``B`` and ``D``, so these are refitted by least squares
on the training trials' output error (the trials start at rest, as the study's do)::

    min_{B, D}  sum_trials sum_k |y_k - C sum_{j<k} A^{k-1-j} B u_j - D u_k|^2

This is one step of a projected alternating least-squares fit, the discrete-time analogue
of the eigenvalue constraint of optimized DMD (BOPDMD's ``eig_constraints``, which projects
continuous-time eigenvalues into the left half-plane). Inputs that are linearly dependent in
the data (antagonistic pairs) get the minimum-norm solution, split alike over each pair.
"""

from __future__ import annotations

import numpy as np

from ..errors import InvalidArgument
from .base import LinearROM


def spectral_radius(a: np.ndarray) -> float:
    """``max |eig(a)|`` (0 for an empty matrix).

    Returns
    -------
    float
    """
    return float(np.abs(np.linalg.eigvals(a)).max()) if a.size else 0.0


def project_spectrum(a: np.ndarray, max_radius: float) -> np.ndarray:
    """``a`` (r, r) with every eigenvalue of modulus above ``max_radius`` scaled onto that circle.

    Returns
    -------
    (r, r) real array; ``a`` itself when its spectrum is inside already

    Examples
    --------
    >>> a = np.array([[1.2, 0.0], [0.0, 0.5]])
    >>> np.diag(project_spectrum(a, 0.99)).round(6)
    array([0.99, 0.5 ])
    """
    lam, v = np.linalg.eig(a)
    outside = np.abs(lam) > max_radius
    if not outside.any():
        return a
    if np.linalg.cond(v) > 1e10:
        raise InvalidArgument("the ROM's state matrix is defective (its eigenvectors are nearly dependent); "
                              "its spectrum cannot be projected")
    lam = np.where(outside, max_radius * lam / np.abs(lam), lam)
    return np.real_if_close(v @ np.diag(lam) @ np.linalg.inv(v), tol=1e6).real


def _input_responses(a: np.ndarray, c: np.ndarray, u: np.ndarray) -> np.ndarray:
    """The regressors of B: ``R[:, :, i, j]`` (p, K) is the output of a unit ``B[i, j]`` under ``u``.

    Returns
    -------
    (p, K, r, m) array
    """
    r, m, k = a.shape[0], u.shape[0], u.shape[1]
    x = np.zeros((r, r, m))  # x[:, i, j]: state driven by e_i u_j
    out = np.empty((c.shape[0], k, r, m))
    for t in range(k):
        out[:, t] = np.einsum("pr,rim->pim", c, x)
        x = np.einsum("rs,sim->rim", a, x) + np.eye(r)[:, :, None] * u[None, None, :, t]
    return out


def stabilize(rom: LinearROM, inputs: list[np.ndarray], outputs: list[np.ndarray],
              max_radius: float = 0.999) -> LinearROM:
    """The ROM with its spectrum in the disc of ``max_radius`` and ``B``, ``D`` refitted (module docstring).

    Parameters
    ----------
    rom : LinearROM
    inputs : the training trials' inputs, each (m, K_i)
    outputs : their centered outputs, each (p, K_i), from rest
    max_radius : in (0, 1]

    Returns
    -------
    LinearROM
        ``rom`` itself when its spectral radius is at most ``max_radius``; otherwise a new one whose
        ``metadata`` adds ``stabilized`` (the radius before, the radius after, the output error
        of the training trials before and after the refit).

    Examples
    --------
    >>> rom = LinearROM(A=[[1.5]], B=[[1.0]], C=[[1.0]], D=[[0.0]], dt=0.01)
    >>> u = np.ones((1, 50))
    >>> y = LinearROM(A=[[0.9]], B=[[0.3]], C=[[1.0]], D=[[0.0]], dt=0.01).simulate(u)
    >>> s = stabilize(rom, [u], [y], max_radius=0.9)
    >>> float(s.A[0, 0]), round(float(s.B[0, 0]), 10)
    (0.9, 0.3)
    """
    if not 0 < max_radius <= 1:
        raise InvalidArgument(f"max_radius must be in (0, 1], got {max_radius}")
    before = spectral_radius(rom.A)
    if before <= max_radius:
        return rom
    a = project_spectrum(rom.A, max_radius)
    has_d = bool(np.abs(rom.D).max() > 0)  # a ROM without feedthrough keeps none: B alone is refitted
    rows, rhs = [], []
    for u, y in zip(inputs, outputs):
        u, y = np.asarray(u, float), np.asarray(y, float)
        if u.shape[0] != rom.m or y.shape[0] != rom.p or u.shape[1] != y.shape[1]:
            raise InvalidArgument(f"a training trial has inputs {u.shape} and outputs {y.shape}; the ROM takes "
                                  f"{rom.m} inputs and gives {rom.p} outputs")
        block = [_input_responses(a, rom.C, u).reshape(rom.p * u.shape[1], rom.r * rom.m)]
        if has_d:
            block.append(np.einsum("pq,jk->pkqj", np.eye(rom.p), u).reshape(rom.p * u.shape[1], rom.p * rom.m))
        rows.append(np.hstack(block))
        rhs.append(y.ravel())
    theta = np.linalg.lstsq(np.vstack(rows), np.concatenate(rhs), rcond=1e-10)[0]
    b = theta[: rom.r * rom.m].reshape(rom.r, rom.m)
    d = theta[rom.r * rom.m:].reshape(rom.p, rom.m) if has_d else np.zeros_like(rom.D)

    def error(bb, dd, aa):
        fitted = LinearROM(aa, bb, rom.C, dd, rom.dt)
        num = sum(np.linalg.norm(np.asarray(y) - fitted.simulate(u)) ** 2 for u, y in zip(inputs, outputs))
        return float(np.sqrt(num / sum(np.linalg.norm(y) ** 2 for y in outputs)))

    projected_only = error(rom.B, rom.D, a)
    info = {"radius_before": before, "radius_after": spectral_radius(a), "max_radius": max_radius,
            "training_error_projected": projected_only, "training_error_refitted": error(b, d, a)}
    return LinearROM(a, b, rom.C, d, rom.dt, method=rom.method, metadata={**rom.metadata, "stabilized": info})
