"""Time stepping and statics for the corotational model.

Backward Euler as SOFA's EulerImplicitSolver, with Rayleigh damping
``C = a M + b K`` and one linearized solve per step::

    [(1 + h a) M + (h b + h^2) K(x_n)] v_{n+1} = M v_n + h (f(x_n) + f_ext(x_n, u_n))
    x_{n+1} = x_n + h v_{n+1}

``newton_iterations > 1`` re-linearizes about the latest iterate until the
residual of the implicit equation drops below ``newton_tol``. Fixed DOFs keep
zero velocity. Linear systems are solved to a relative residual ``tol``
(:mod:`eelrom.fem.linear_solve`).
"""

from __future__ import annotations

from contextlib import ExitStack
from dataclasses import dataclass, field

import numba
import numpy as np
import scipy.linalg as sla
import scipy.sparse as sp

from ..errors import SimulationDiverged
from .model import CorotationalModel
from .linear_solve import GeneralLU, LinearSolver, blas_controller, step_mkl_threads
from .params import Integrator
from .pressure import pressure_force

#: the most threads of the time step's element pass; each holds a force vector and tangent
#: data of its own (8 bytes per nonzero)
PASS_MAX_THREADS = 8
#: elements per thread of the element pass, at least: below, starting the threads costs more
#: than they save (bench_fom prints the pass on one thread and on the step's threads per mesh)
PASS_MIN_ELEMENTS = 4000


@dataclass
class State:
    """Positions and velocities, (3N,) each."""

    x: np.ndarray
    v: np.ndarray
    time: float = 0.0
    step: int = 0


@dataclass
class Simulator:
    """Integrates a :class:`CorotationalModel` under chamber pressures.

    Parameters
    ----------
    model : CorotationalModel
    tris : (T, 3) chamber wall triangles (normals out of the cavity)
    tri_chamber : (T,) chamber index of each triangle
    integrator : Integrator
    chamber_inputs : (C, m) chamber pressures per unit input; None: one input per chamber

    Attributes
    ----------
    mkl_threads : int or None
        PARDISO's threads in :meth:`step` (:func:`~eelrom.fem.linear_solve.step_mkl_threads`;
        None: MKL's own setting)
    pass_threads : int
        the element pass's threads in :meth:`step`: ``mkl_threads`` (at most
        :data:`PASS_MAX_THREADS`, and one per :data:`PASS_MIN_ELEMENTS` elements), 1 where
        that is None
    """

    model: CorotationalModel
    tris: np.ndarray
    tri_chamber: np.ndarray
    integrator: Integrator = field(default_factory=Integrator)
    chamber_inputs: np.ndarray | None = None

    def __post_init__(self):
        c = self.integrator
        m = self.model
        self.solver = LinearSolver(c.linear_solver, c.tol, c.refactor_iterations, c.cg_max_iterations,
                                   free=m.free if c.warp_preconditioner else None,
                                   factorization=c.factorization,
                                   refactor_cost=c.refactor_cost, factor_precision=c.factor_precision)
        self.mass_free = m.mass_dof[m.free]
        self.gravity_force = (m.mass[:, None] * np.asarray(c.gravity)[None, :]).ravel()
        self.state = State(x=m.nodes.ravel().copy(), v=np.zeros(m.n_dof))
        self._history, self._next, self._filled = None, 0, 0
        self._blas, self._mkl, self.mkl_threads = None, None, None
        if self.solver.factorization == "pardiso":
            self._blas, self._mkl = blas_controller("openblas"), blas_controller("mkl")
            # PARDISO's threads, chosen once per simulator (a trial, a control run) from the cores
            # free now and recorded in the artifact's meta: the count changes PARDISO's rounding
            self.mkl_threads = step_mkl_threads()

    @property
    def pass_threads(self) -> int:
        """The element pass's threads in :meth:`step` (see the class docstring)."""
        return max(1, min(self.mkl_threads or 1, PASS_MAX_THREADS, numba.config.NUMBA_NUM_THREADS,
                          len(self.model.tets) // PASS_MIN_ELEMENTS))

    def tri_pressure(self, u: np.ndarray) -> np.ndarray:
        """Pressure (kPa) on each wall triangle, (T,), under inputs ``u`` (m,).

        Returns
        -------
        (T,) ndarray
        """
        u = np.asarray(u, float)
        return (u if self.chamber_inputs is None else self.chamber_inputs @ u)[self.tri_chamber]

    def external_force(self, x: np.ndarray, u: np.ndarray) -> np.ndarray:
        """The loads on the body.

        Returns
        -------
        (n,) ndarray
            Pressure (follower) and gravity loads at ``x`` (3N,) under inputs ``u`` (m,), over the free DOFs.
        """
        return pressure_force(x, self.tris, self.tri_pressure(u), self.model.n_dof) + self.gravity_force

    def reset(self) -> None:
        self.state = State(x=self.model.nodes.ravel().copy(), v=np.zeros(self.model.n_dof))
        self._history, self._next, self._filled = None, 0, 0

    def _initial_guess(self, lhs: sp.csr_matrix, rhs: np.ndarray, v: np.ndarray) -> np.ndarray:
        """CG's start: the Galerkin solution of ``lhs v = rhs`` over the span of the last
        ``integrator.guess_history`` velocities (free DOFs), which contains every polynomial
        extrapolation of them and is optimal among those in the energy norm; ``v`` (n,) at first.

        The span's orthonormal basis is SciPy's economic Householder QR, which keeps the
        small directions that carry the higher-order extrapolation (a Gram-matrix basis
        loses them: twice the CG iterations); it costs under one CG iteration at every size.
        """
        if self._filled == 0:
            return v
        q = sla.qr(self._history[:, :self._filled], mode="economic", check_finite=False)[0]  # (n, k)
        try:
            return q @ np.linalg.solve(q.T @ (lhs @ q), q.T @ rhs)
        except np.linalg.LinAlgError:
            return v

    def _remember(self, v_free: np.ndarray) -> None:
        """Keep ``v_free`` (n,) in the ring of recent velocities (the column order does not matter)."""
        if self._history is None:
            self._history = np.zeros((len(v_free), self.integrator.guess_history), order="F")
        k = self._history.shape[1]
        self._history[:, self._next] = v_free
        self._next = (self._next + 1) % k
        self._filled = min(self._filled + 1, k)

    def step(self, u: np.ndarray) -> State:
        """Advance one time step with input ``u`` (m,) held over the step.

        Returns
        -------
        State
            The state after the step (positions and velocities (3N,)).
        """
        # numpy's OpenBLAS on one thread meanwhile: its threads spin after each call and would take
        # the cores from PARDISO's
        with ExitStack() as limits:
            if self._blas is not None:
                limits.enter_context(self._blas.limit(limits=1))
            if self._mkl is not None and self.mkl_threads is not None:
                limits.enter_context(self._mkl.limit(limits=self.mkl_threads))
            return self._advance(u)

    def _advance(self, u: np.ndarray) -> State:
        c, m, s = self.integrator, self.model, self.state
        h, a, b = c.dt, c.rayleigh_mass, c.rayleigh_stiffness
        free = m.free
        mv = self.mass_free * s.v[free]
        v_new = s.v.copy()
        x_lin = s.x
        for it in range(c.newton_iterations):
            f_int, k = m.force_and_tangent(x_lin, threads=self.pass_threads)
            f = (f_int + self.external_force(x_lin, u))[free]
            # (1 + h a) M + (h b + h^2) K on K's own pattern: no sparse addition in the step loop
            lhs = sp.csr_matrix((k.data * (h * b + h * h), k.indices, k.indptr), shape=k.shape)
            lhs.data[m.assembler.diagonal_slots] += (1 + h * a) * self.mass_free
            if it == 0:
                rhs = mv + h * f
                # SOFA's linearization about x_n uses f(x_n) and K(x_n)
                guess = self._initial_guess(lhs, rhs, s.v[free])
                rot = m.nodal_rotations(s.x) if c.warp_preconditioner and c.linear_solver == "pcg" else None
                v_free = self.solver.solve(lhs, rhs, guess=guess, rotations=rot)
            else:
                # Newton on g(v) = (1+ha) M v - M v_n - h (f(x_n + h v) - b K v) = 0
                g = (1 + h * a) * self.mass_free * v_free - mv - h * (f - b * (k @ v_free))
                if np.linalg.norm(g) <= c.newton_tol * max(np.linalg.norm(mv + h * f), 1e-30):
                    break
                v_free = v_free - self.solver.solve(lhs, g)
            v_new[free] = v_free
            x_lin = s.x + h * v_new
        x_new = s.x + h * v_new
        self._remember(v_new[free])
        self.state = State(x=x_new, v=v_new, time=s.time + h, step=s.step + 1)
        self._check(self.state)
        return self.state

    def _check(self, s: State) -> None:
        if not np.isfinite(s.x).all():
            raise SimulationDiverged(f"step {s.step}: the state is not finite")
        ratio = self.model.min_volume_ratio(s.x)
        if ratio <= 0:
            raise SimulationDiverged(f"step {s.step}: an element inverted (volume ratio {ratio:.3g})")

    def static_solve(self, u: np.ndarray, x0: np.ndarray | None = None, load_steps: int = 1,
                     tol: float = 1e-8, max_iterations: int = 300, shift: float = 1e-6) -> np.ndarray:
        """Equilibrium ``f_int(x) + f_ext(x, u) = 0`` (follower loads) by corotational Newton.

        The iteration matrix is ``K(x) + shift * k_scale/m_scale * M``: the elastic
        corotational stiffness, as in the time step, and a small mass shift that only
        regularizes rigid modes the constraints leave free (e.g. rotation about the pivot
        line) without moving the equilibrium. It omits both the rotation (stress) derivative
        of the internal force and the follower-load derivative of the pressure. These two
        nearly cancel on pressurized walls; adding only the second makes the matrix
        indefinite on a clamped thin-walled body (a finger stalls far below the
        pressure it carries), while ``K`` alone is positive definite, so the iteration
        converges linearly and backtracking keeps it monotone. Iteration stops when the
        residual or the increment falls below ``tol``.

        Returns
        -------
        (3N,) ndarray
            The equilibrium positions.
        """
        m = self.model
        free = m.free
        x = m.nodes.ravel().copy() if x0 is None else np.array(x0, float)
        scale = shift * m.tangent(x).diagonal().mean() / self.mass_free.mean()
        reg = sp.diags(scale * self.mass_free)
        u = np.asarray(u, float)

        def residual(xx, ul):
            return (m.internal_force(xx) + self.external_force(xx, ul))[free]

        for ls in range(1, load_steps + 1):
            ul = u * ls / load_steps
            ref = max(np.linalg.norm(self.external_force(x, ul)[free]), 1e-30)
            res = residual(x, ul)
            lu, last = None, None
            for it in range(max_iterations):
                norm = np.linalg.norm(res)
                if norm <= tol * ref:
                    break
                # modified Newton: keep the factorization while it still contracts well
                fresh = lu is None or it % 10 == 0 or (last is not None and norm > 0.5 * last)
                if fresh:
                    lu = GeneralLU(m.tangent(x) + reg)
                last = norm
                dx = lu.solve(res)
                # backtracking: the approximate tangent can overshoot on thin pressurized walls
                trial, res_t = self._backtrack(x, dx, ul, norm, residual)
                if trial is None and not fresh:
                    lu, last = None, None  # the reused factorization went stale: refactor and retry
                    continue
                if trial is None:
                    if norm <= 1e-6 * ref:
                        break  # at the round-off floor of the approximate tangent: converged
                    raise SimulationDiverged(f"the static solve stalled at load {ls}/{load_steps} (residual "
                                             f"{norm / ref:.2e}); the load may exceed what the structure carries")
                step = np.linalg.norm(trial - x)
                x, res = trial, res_t
                if step <= tol * max(np.linalg.norm(x - m.nodes.ravel()), 1e-30):
                    break
            else:
                raise SimulationDiverged(f"the static solve did not converge in {max_iterations} iterations "
                                         f"(residual {np.linalg.norm(res) / ref:.2e}); use more load steps")
        return x

    def _backtrack(self, x, dx, ul, norm, residual, halvings: int = 8):
        """First of x + dx, x + dx/2, ... that keeps elements positive and lowers the residual."""
        free = self.model.free
        step = 1.0
        for _ in range(halvings):
            trial = x.copy()
            trial[free] += step * dx
            if self.model.min_volume_ratio(trial) > 0:
                res_t = residual(trial, ul)
                if np.linalg.norm(res_t) < norm:
                    return trial, res_t
            step *= 0.5
        return None, None
