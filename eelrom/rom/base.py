"""The linear reduced-order model shared by every method, and zero-order-hold discretization.

Convention everywhere (docs/design.md): ``x_{k+1} = A x_k + B u_k``, ``y_k = C x_k + D u_k``.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Iterator

import numpy as np
from scipy.linalg import expm

from .linalg import numerical_rank


def zero_order_hold(ac: np.ndarray, bc: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """Exact discretization of ``x' = Ac x + Bc u`` with ``u`` held over each step.

    Uses the block exponential ``expm([[Ac, Bc], [0, 0]] dt) = [[Ad, Bd], [0, I]]``,
    which is valid for singular ``Ac`` (unlike ``Ac^{-1} (Ad - I) Bc``).

    Parameters
    ----------
    ac : (r, r)
    bc : (r, m)
    dt : float

    Returns
    -------
    ad : (r, r)
    bd : (r, m)

    Examples
    --------
    >>> ad, bd = zero_order_hold([[-1.0]], [[1.0]], 0.1)  # x' = -x + u
    >>> bool(np.isclose(ad[0, 0], np.exp(-0.1))), bool(np.isclose(bd[0, 0], 1 - np.exp(-0.1)))
    (True, True)
    """
    ac = np.atleast_2d(np.asarray(ac, float))
    bc = np.asarray(bc, float).reshape(ac.shape[0], -1)
    r, m = bc.shape
    block = np.zeros((r + m, r + m))
    block[:r, :r] = ac
    block[:r, r:] = bc
    e = expm(block * dt)
    return e[:r, :r], e[:r, r:]


def input_span(inputs: Iterable[np.ndarray], rtol: float = 1e-6) -> np.ndarray:
    """Orthonormal basis (m, k) of the space the training inputs span.

    Parameters
    ----------
    inputs : iterable of (m, K_i) input histories
    rtol : singular values of the stacked inputs (m, sum K_i) above ``rtol`` times the
        largest count; k is their number (0 for all-zero inputs)

    Returns
    -------
    (m, k) array

    Examples
    --------
    >>> s = np.sin(0.1 * np.arange(100))
    >>> input_span([np.vstack([s, -s, 0 * s])]).round(4).T  # one antagonistic pair, driven
    array([[-0.7071,  0.7071,  0.    ]])
    """
    u = np.hstack([np.asarray(x, float) for x in inputs])
    q, s, _ = np.linalg.svd(u, full_matrices=False)
    return q[:, :numerical_rank(s, rtol)]


def as_trial_list(a) -> list[np.ndarray]:
    """One (dim, K) array or a list of them (one per trial) -> list of float arrays.

    Returns
    -------
    list of (dim, K_i) ndarray
    """
    return list(trial_arrays(a))


def trial_arrays(a) -> Iterator[np.ndarray]:
    """Like :func:`as_trial_list`, one trial at a time; entries may be callables that load a trial.

    Lets a fit stream trials from disk (a projection per trial) with one trial in memory.
    """
    if isinstance(a, np.ndarray) and a.ndim == 2:
        yield np.asarray(a, float)
        return
    for x in a:
        yield np.asarray(x() if callable(x) else x, float)


@dataclass
class LinearROM:
    """A discrete-time linear state-space model.

    Attributes
    ----------
    A : (r, r)
    B : (r, m)
    C : (p, r)
    D : (p, m)
    dt : float
        Sampling time (s).
    method : str
        'lopinf', 'dmdc' or 'era'.
    metadata : dict
        Training details (trials, basis size, solver residuals, ...).

    Examples
    --------
    >>> rom = LinearROM(A=[[0.5]], B=[[1.0]], C=[[2.0]], D=[[0.0]], dt=0.1)
    >>> rom.r, rom.m, rom.p
    (1, 1, 1)
    """

    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    D: np.ndarray
    dt: float
    method: str = ""
    metadata: dict = field(default_factory=dict)

    def __post_init__(self):
        self.A = np.atleast_2d(np.asarray(self.A, float))
        r = self.A.shape[0]
        self.B = np.asarray(self.B, float).reshape(r, -1)
        self.C = np.asarray(self.C, float).reshape(-1, r)
        self.D = np.asarray(self.D, float).reshape(self.C.shape[0], self.B.shape[1])

    @property
    def r(self) -> int:
        """The state dimension."""
        return self.A.shape[0]

    @property
    def m(self) -> int:
        """The number of inputs."""
        return self.B.shape[1]

    @property
    def p(self) -> int:
        """The number of outputs."""
        return self.C.shape[0]

    def simulate(self, inputs: np.ndarray, x0: np.ndarray | None = None, return_states: bool = False):
        """Open-loop response.

        Parameters
        ----------
        inputs : (m, K)
        x0 : (r,), default zeros

        Returns
        -------
        outputs : (p, K)
        states : (r, K), only when ``return_states``

        Examples
        --------
        >>> rom = LinearROM(A=[[0.5]], B=[[1.0]], C=[[2.0]], D=[[0.0]], dt=0.1)
        >>> rom.simulate(np.ones((1, 4)))
        array([[0. , 2. , 3. , 3.5]])
        """
        u = np.asarray(inputs, float).reshape(self.m, -1)
        k = u.shape[1]
        x = np.zeros((self.r, k))
        if x0 is not None:
            x[:, 0] = x0
        for i in range(k - 1):
            x[:, i + 1] = self.A @ x[:, i] + self.B @ u[:, i]
        y = self.C @ x + self.D @ u
        return (y, x) if return_states else y

    def markov_parameters(self, n: int) -> np.ndarray:
        """``[D, CB, CAB, ..., CA^{n-2}B]`` as an array (n, p, m).

        Returns
        -------
        (n, p, m) array
            Entry ``i`` is the response at step ``i`` to a unit pulse at step 0.

        Examples
        --------
        >>> rom = LinearROM(A=[[0.5]], B=[[1.0]], C=[[2.0]], D=[[0.0]], dt=0.1)
        >>> rom.markov_parameters(3)[:, 0, 0]
        array([0., 2., 1.])
        """
        out = np.empty((n, self.p, self.m))
        out[0] = self.D
        ab = self.B.copy()
        for i in range(1, n):
            out[i] = self.C @ ab
            ab = self.A @ ab
        return out

    def arrays(self) -> dict[str, np.ndarray]:
        """The operators by name.

        Returns
        -------
        dict
            ``A``, ``B``, ``C``, ``D``.

        Examples
        --------
        >>> sorted(LinearROM(A=[[0.5]], B=[[1.0]], C=[[2.0]], D=[[0.0]], dt=0.1).arrays())
        ['A', 'B', 'C', 'D']
        """
        return {"A": self.A, "B": self.B, "C": self.C, "D": self.D}

    def save(self, path, **extra) -> Path:
        """Write the model to an NPZ file (``A``, ``B``, ``C``, ``D``, ``dt``, ``method``, the
        metadata as JSON and the arrays ``extra`` names); numpy adds ``.npz`` to a path without it.

        Returns
        -------
        Path
            The file written.

        Examples
        --------
        >>> import pathlib, tempfile
        >>> rom = LinearROM(A=[[0.9]], B=[[1.0]], C=[[2.0]], D=[[0.0]], dt=0.01, method="era")
        >>> LinearROM.load(rom.save(pathlib.Path(tempfile.mkdtemp()) / "rom")).A
        array([[0.9]])
        """
        import json

        path = Path(path)
        path = path if path.suffix == ".npz" else path.with_name(path.name + ".npz")
        meta = json.dumps(self.metadata, default=lambda o: o.tolist() if hasattr(o, "tolist") else str(o))
        np.savez(path, **extra, **self.arrays(), dt=self.dt, method=self.method, metadata=meta)
        return path

    @classmethod
    def load(cls, path) -> "LinearROM":
        """The model :meth:`save` wrote to ``path``.

        Returns
        -------
        LinearROM
        """
        import json

        with np.load(path, allow_pickle=False) as f:
            return cls(A=f["A"], B=f["B"], C=f["C"], D=f["D"], dt=float(f["dt"]), method=str(f["method"]),
                       metadata=json.loads(str(f["metadata"])))
