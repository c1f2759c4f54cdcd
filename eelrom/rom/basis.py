"""POD bases from trajectories that need not fit in memory together.

Each trial ``X_i`` (n, K_i) is compressed on its own by the method of snapshots
(``X_i^T X_i`` is only K_i x K_i) to ``W_i = U_i S_i`` of at most
``per_trial_rank`` columns and merged into the running ``W = U S`` of the
trials before it by the SVD of ``[W, W_i]``, again through its small Gram
matrix, keeping at most ``c = max(rank, per_trial_rank)`` columns. Memory is one
trial plus ``n x 2c``, whatever the number of trials. With
``per_trial_rank >= K_i`` and ``c`` at least the rank of the data this is
exactly the SVD of the concatenated snapshot matrix; smaller ranks drop only
directions whose singular values are below the kept ones. One decomposition
serves every r of a sweep.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable, Iterable, Sequence

import numpy as np

from ..errors import InvalidArgument
from .linalg import gram_eig, numerical_rank

from .base import trial_arrays


@dataclass
class PODBasis:
    """Left singular vectors and singular values of the snapshot set.

    Attributes
    ----------
    vectors : (n, k) orthonormal columns, by decreasing singular value
    values : (k,) singular values

    Examples
    --------
    >>> from eelrom.rom import pod_basis
    >>> rng = np.random.default_rng(0)
    >>> x = rng.standard_normal((50, 3)) @ rng.standard_normal((3, 200))  # rank 3
    >>> pod_basis([x[:, :100], x[:, 100:]], rank=5).vectors.shape  # the numerical rank caps it
    (50, 3)
    """

    vectors: np.ndarray
    values: np.ndarray

    def truncate(self, r: int) -> np.ndarray:
        """The first ``r`` vectors.

        Returns
        -------
        (n, r) array

        Examples
        --------
        >>> PODBasis(vectors=np.eye(4, 3), values=np.array([3.0, 2.0, 1.0])).truncate(2).shape
        (4, 2)
        """
        if r > self.vectors.shape[1]:
            raise InvalidArgument(f"the basis has {self.vectors.shape[1]} vectors, {r} requested")
        return self.vectors[:, :r]


def _gram_svd(w: np.ndarray, rank: int, rtol: float) -> tuple[np.ndarray, np.ndarray]:
    """Thin SVD of ``w`` (n, c) from its Gram matrix: returns ``(U S, S)`` with ``rank`` columns at most."""
    s, evecs = gram_eig(w.T @ w)
    k = min(rank, numerical_rank(s, rtol))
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

    Returns
    -------
    PODBasis
        At most ``rank`` vectors, fewer where the data's numerical rank is lower.

    Examples
    --------
    >>> rng = np.random.default_rng(0)
    >>> x = rng.standard_normal((50, 3)) @ rng.standard_normal((3, 200))
    >>> b = pod_basis([x[:, :100], x[:, 100:]], rank=2)
    >>> bool(np.allclose(b.vectors.T @ b.vectors, np.eye(2)))
    True
    """
    us = s = None
    keep = max(rank, per_trial_rank)
    for x in trial_arrays(trials):
        part, _ = _gram_svd(x, per_trial_rank, rtol)
        del x
        us, s = _gram_svd(part if us is None else np.concatenate([us, part], axis=1), keep, rtol)
    if us is None:
        raise InvalidArgument("no trials to build a POD basis from")
    us, s = us[:, :rank], s[:rank]
    return PODBasis(vectors=us / s, values=s)
