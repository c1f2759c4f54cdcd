"""The time stepping against closed forms: backward Euler's modal recurrence with Rayleigh damping,
the settled state under a constant load, the linear solvers against each other, Newton's residual,
and gravity."""

import numpy as np
import pytest
import scipy.linalg as sla
import scipy.sparse.linalg as spla

from eelrom.fem.params import Integrator
from eelrom.fem.model import CorotationalModel
from eelrom.fem.simulator import Simulator
from test_fem import cantilever, closed_cavity_block


def first_mode(model):
    """(omega, phi): the lowest circular frequency and M-normalized mode (full DOF vector) of K phi = w^2 M phi
    at rest, by a dense generalized eigensolve (scipy)."""
    free = model.free
    k = model.tangent(model.nodes.ravel()).toarray()
    m = model.mass_dof[free]
    w2, vecs = sla.eigh(k, np.diag(m), subset_by_index=[0, 0])
    phi = np.zeros(model.n_dof)
    phi[free] = vecs[:, 0]
    return float(np.sqrt(w2[0])), phi


def simulator(model, **integrator):
    cfg = {"dt": 0.01, "linear_solver": "direct", **integrator}
    return Simulator(model, np.zeros((0, 3), int), np.zeros(0, int), Integrator(**cfg))


def modal_history(sim, phi, steps):
    """q_n = phi^T M (x_n - X) over ``steps`` steps from the current state."""
    m, rest = sim.model.mass_dof, sim.model.nodes.ravel()
    return np.array([phi @ (m * (sim.step(np.zeros(0)).x - rest)) for _ in range(steps)])


@pytest.mark.parametrize("alpha, beta", [(0.0, 0.0), (2.0, 0.0), (0.0, 3e-4), (1.0, 1e-4)])
def test_backward_euler_follows_its_modal_recurrence_with_rayleigh_damping(alpha, beta):
    """Backward Euler on M q'' + (a M + b K) q' + K q = 0 advances each mode by the roots of
    D z^2 - (2 + h c) z + 1 = 0, D = 1 + h c + h^2 w^2, c = a + b w^2: its positions obey
    q_{n+1} = (2 + h c)/D q_n - q_{n-1}/D. The FEM's first-mode amplitude, released from a small
    first-mode shape, is fitted to that recurrence and compared with w from scipy's eigensolve."""
    model, _ = cantilever(12, 3, 2)
    omega, phi = first_mode(model)
    h = 2 * np.pi / omega / 60  # 60 steps per period
    sim = simulator(model, dt=h, rayleigh_mass=alpha, rayleigh_stiffness=beta)
    sim.state.x = model.nodes.ravel() + 1e-6 * phi / np.abs(phi).max()  # small: linear
    q = modal_history(sim, phi, 120)
    coef = np.linalg.lstsq(np.stack([q[1:-1], q[:-2]], axis=1), q[2:], rcond=None)[0]
    c = alpha + beta * omega**2
    d = 1 + h * c + h * h * omega**2
    assert coef == pytest.approx([(2 + h * c) / d, -1 / d], rel=1e-6)
    # the decay per step is |z| = D^(-1/2): undamped, backward Euler's own numerical damping
    assert np.abs(np.roots([d, -(2 + h * c), 1])).max() == pytest.approx(d ** -0.5, rel=1e-12)


def test_the_free_vibration_frequency_is_the_meshes_own_eigenfrequency():
    """Free vibration at h = T/400: the zero crossings give the frequency of the discrete roots above,
    which at this step is the mesh's eigenfrequency to 0.1%."""
    model, tip = cantilever(16, 4, 2)
    omega, phi = first_mode(model)
    h = 2 * np.pi / omega / 400
    sim = simulator(model, dt=h)
    sim.state.x = model.nodes.ravel() + 1e-6 * phi / np.abs(phi).max()
    q = modal_history(sim, phi, 1300)
    up = np.flatnonzero(np.diff(np.sign(q)) > 0)
    f_fem = 1 / (np.mean(np.diff(up)) * h)
    d = 1 + h * h * omega**2
    f_discrete = np.abs(np.angle(np.roots([d, -2, 1])[0])) / (2 * np.pi * h)
    assert f_fem == pytest.approx(f_discrete, rel=2e-3)
    assert f_discrete == pytest.approx(omega / (2 * np.pi), rel=1e-3)


def cavity_model():
    """The closed-cavity block with its bottom face fixed."""
    nodes, tets, tris = closed_cavity_block()
    fixed = np.flatnonzero(np.isclose(nodes[:, 1], 0.0))
    model = CorotationalModel(nodes, tets, np.full(len(tets), 1000.0), 0.3, np.full(len(nodes), 1e-3), fixed)
    return model, tris


def test_a_constant_pressure_settles_to_the_static_solution():
    """Heavily damped steps under a constant chamber pressure end at static_solve's equilibrium."""
    model, tris = cavity_model()
    sim = Simulator(model, tris, np.zeros(len(tris), int),
                    Integrator(dt=0.01, rayleigh_mass=20.0, rayleigh_stiffness=0.01, linear_solver="direct",
                               newton_iterations=5, newton_tol=1e-12))
    u = np.array([30.0])
    x_static = sim.static_solve(u, tol=1e-12)
    for _ in range(400):
        state = sim.step(u)
    disp = x_static - model.nodes.ravel()
    assert np.linalg.norm(state.x - x_static) < 1e-6 * np.linalg.norm(disp)
    assert np.abs(state.v).max() < 1e-6 * np.abs(disp).max() / 0.01


def released_cantilever(**integrator):
    model, tip = cantilever(12, 3, 2)
    omega, phi = first_mode(model)
    sim = simulator(model, dt=2 * np.pi / omega / 40, **integrator)
    sim.state.x = model.nodes.ravel() + 0.2 * phi / np.abs(phi).max()  # 5% of the length: nonlinear
    return sim


@pytest.mark.parametrize("solver", [{"linear_solver": "pcg", "tol": 1e-12, "factorization": "superlu"},
                                    {"linear_solver": "sofa_cg", "tol": 1e-12, "cg_max_iterations": 5000}])
def test_iterative_solvers_follow_the_direct_one(solver):
    ref, other = released_cantilever(), released_cantilever(**solver)
    for _ in range(30):
        xa, xb = ref.step(np.zeros(0)).x, other.step(np.zeros(0)).x
    disp = xa - ref.model.nodes.ravel()
    assert np.linalg.norm(xb - xa) < 1e-8 * np.linalg.norm(disp)


def test_a_truncated_sofa_cg_departs_from_the_converged_step():
    ref, capped = released_cantilever(), released_cantilever(linear_solver="sofa_cg", tol=1e-12, cg_max_iterations=3)
    for _ in range(10):
        xa, xb = ref.step(np.zeros(0)).x, capped.step(np.zeros(0)).x
    disp = xa - ref.model.nodes.ravel()
    assert np.linalg.norm(xb - xa) > 1e-3 * np.linalg.norm(disp)


def euler_residual(sim, x0, v0, state, alpha):
    """|| M (v' - v)/h + a M v' - f_int(x') || / || M v'/h ||: backward Euler's nonlinear equation (b = 0)."""
    m, free, h = sim.model, sim.model.free, sim.integrator.dt
    mass = m.mass_dof[free]
    r = mass * (state.v[free] - v0[free]) / h + alpha * mass * state.v[free] - m.internal_force(state.x)[free]
    return np.linalg.norm(r) / np.linalg.norm(mass * state.v[free] / h)


def test_newton_iterations_solve_the_nonlinear_euler_equation():
    """One linearized solve (SOFA's) leaves a residual of the implicit equation at large rotation;
    Newton iterations drive it to the Newton tolerance."""
    residuals = {}
    for n in (1, 20):
        sim = released_cantilever(rayleigh_mass=0.5, newton_iterations=n, newton_tol=1e-12)
        for _ in range(5):
            x0, v0 = sim.state.x.copy(), sim.state.v.copy()
            state = sim.step(np.zeros(0))
        residuals[n] = euler_residual(sim, x0, v0, state, 0.5)
    assert residuals[1] > 1e-4
    assert residuals[20] < 1e-9


def test_gravity_loads_each_node_with_its_weight():
    """A cantilever's static sag under Earth's gravity (9810 mm/s^2; the sag is 1e-4 of its length) is
    the linear solve K u = M g (scipy), and it sags toward g."""
    model, tip = cantilever(12, 3, 2)
    g = np.array([0.0, -9810.0, 0.0])
    sim = simulator(model, gravity=tuple(g))
    x = sim.static_solve(np.zeros(0), tol=1e-9)
    f = (model.mass[:, None] * g[None, :]).ravel()
    u = np.zeros(model.n_dof)
    u[model.free] = spla.spsolve(model.tangent(model.nodes.ravel()).tocsc(), f[model.free])
    disp = x - model.nodes.ravel()
    assert np.linalg.norm(disp - u) < 1e-4 * np.linalg.norm(u)  # geometric nonlinearity at 1e-4 of the length
    assert disp.reshape(-1, 3)[tip, 1].mean() < 0
