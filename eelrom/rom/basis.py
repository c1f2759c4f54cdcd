"""POD bases from trajectories that need not fit in memory together.

Each trial ``X_i`` (n, K_i) is compressed on its own by the method of snapshots
(``X_i^T X_i`` is only K_i x K_i) to ``W_i = U_i S_i`` of at most
``per_trial_rank`` columns; the POD of all trials is then the SVD of
``[W_1, ..., W_T]``, again through its small Gram matrix. With
``per_trial_rank >= K_i`` this is exactly the SVD of the concatenated snapshot
matrix; with smaller ranks it drops only directions whose per-trial singular
values are below the kept ones. One decomposition serves every r of a sweep.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable, Iterable, Sequence

import numpy as np


@dataclass
class PODBasis:
    """Left singular vectors and singular values of the snapshot set.

    Attributes
    ----------
    vectors : (n, k) orthonormal columns, by decreasing singular value
    values : (k,) singular values
    """

    vectors: np.ndarray
    values: np.ndarray

    def truncate(self, r: int) -> np.ndarray:
        if r > self.vectors.shape[1]:
            raise ValueError(f"the basis has {self.vectors.shape[1]} vectors, {r} requested")
        return self.vectors[:, :r]


def _gram_svd(w: np.ndarray, rank: int, rtol: float) -> tuple[np.ndarray, np.ndarray]:
    """Thin SVD of ``w`` (n, c) from its Gram matrix: returns ``(U S, S)`` with ``rank`` columns at most."""
    g = w.T @ w
    evals, evecs = np.linalg.eigh(g)
    order = np.argsort(evals)[::-1]
    evals, evecs = np.clip(evals[order], 0, None), evecs[:, order]
    s = np.sqrt(evals)
    keep = s > rtol * s[0] if s.size and s[0] > 0 else np.zeros(0, bool)
    k = min(rank, int(keep.sum()))
    return w @ evecs[:, :k], s[:k]


def pod_basis(trials: Iterable[np.ndarray] | Sequence[Callable[[], np.ndarray]], rank: int,
              per_trial_rank: int = 200, rtol: float = 1e-7) -> PODBasis:
    """POD basis of the union of trials, one trial in memory at a time.

    Parameters
    ----------
    trials : arrays (n, K_i) or callables returning them (loaded one at a time)
    rank : number of basis vectors to return
    per_trial_rank : columns kept per trial before the merge
    rtol : singular values below ``rtol * s_max`` are dropped (numerical rank; Gram-based
        singular values are accurate to about sqrt(machine eps) relative)
    """
    parts = []
    for t in trials:
        x = np.asarray(t() if callable(t) else t, float)
        us, _ = _gram_svd(x, per_trial_rank, rtol)
        parts.append(us)
    w = np.concatenate(parts, axis=1)
    us, s = _gram_svd(w, rank, rtol)
    return PODBasis(vectors=us / s, values=s)
