"""Corotational FEM against closed-form answers: beam theory, rigid motions, vibration, cavities."""

import os
import sys

import numpy as np
import pytest
import scipy.sparse as sp
import scipy.sparse.linalg as spla
from scipy.spatial.transform import Rotation

from eelrom.fem.params import Integrator
from eelrom.fem.model import CorotationalModel, reference_force
from eelrom.fem.pressure import cavity_volumes, pressure_force
from eelrom.fem.simulator import Simulator
from meshes import box_mesh

E, NU = 1.0e4, 0.3


def needs_pardiso():
    """PARDISO is a dependency on x86_64 Linux and Windows (pyproject); elsewhere eelrom uses SuperLU."""
    import platform

    if platform.machine() == "x86_64" and sys.platform != "darwin":
        import pypardiso  # noqa: F401  (a dependency on this platform: a failed import is a broken install)
    else:
        pytest.skip("PARDISO (MKL) is installed on x86_64 Linux and Windows only")


def cantilever(nx, ny, nz, length=4.0, height=1.0, width=0.5, rotation="polar", density=1e-6):
    nodes, tets = box_mesh(nx, ny, nz, length, height, width)
    vol = length * height * width
    mass = np.full(len(nodes), density * vol / len(nodes))
    fixed = np.flatnonzero(np.isclose(nodes[:, 0], 0.0))
    model = CorotationalModel(nodes, tets, np.full(len(tets), E), NU, mass, fixed, rotation)
    tip = np.flatnonzero(np.isclose(nodes[:, 0], length))
    return model, tip


def timoshenko_tip(p, length=4.0, height=1.0, width=0.5, nu=NU):
    inertia = width * height**3 / 12
    shear = E / (2 * (1 + nu))
    kappa = 10 * (1 + nu) / (12 + 11 * nu)
    return p * length**3 / (3 * E * inertia) + p * length / (kappa * shear * width * height)


def linear_tip_deflection(model, tip, p):
    f = np.zeros(model.n_dof)
    f[3 * tip + 1] = -p / len(tip)
    u = np.zeros(model.n_dof)
    u[model.free] = spla.spsolve(model.tangent(model.nodes.ravel()).tocsc(), f[model.free])
    return -u[3 * tip + 1].mean()


def test_kernel_matches_numpy_reference():
    from eelrom.fem.kernels import B

    model, _ = cantilever(5, 2, 2)
    assert len(model.tets) % B != 0  # a partly filled last block
    rng = np.random.default_rng(1)
    q = Rotation.from_rotvec([0.4, -0.9, 0.3]).as_matrix()
    x = (model.nodes @ q.T + 0.01 * rng.standard_normal(model.nodes.shape)).ravel()
    for rot, tangent in [("polar", "projected"), ("polar", "corotational"), ("large", "projected"),
                         ("large", "corotational")]:
        m = CorotationalModel(model.nodes, model.tets, np.full(len(model.tets), E), NU, model.mass,
                              model.fixed_nodes, rot, tangent)
        f, k = m.force_and_tangent(x)
        f_ref, k_ref = reference_force(m, x)
        assert np.allclose(f, f_ref, rtol=1e-10, atol=1e-12 * np.abs(f_ref).max())
        assert abs(k - k_ref).max() <= 1e-10 * abs(k_ref).max()


def test_threaded_element_pass_matches_one_thread_and_reports_an_inverted_element(monkeypatch):
    from eelrom.fem import simulator as simulator_module
    from eelrom.fem.kernels import B

    model, _ = cantilever(8, 2, 2)
    assert len(model.tets) > 3 * B  # every range of the three holds elements
    rng = np.random.default_rng(2)
    x = (model.nodes + 0.01 * rng.standard_normal(model.nodes.shape)).ravel()
    f1, k1 = model.force_and_tangent(x)
    f_ref, k_ref = reference_force(model, x)
    for threads in (2, 3, 7):  # 7: more ranges than the machine's threads, some of them short
        f, k = model.force_and_tangent(x, threads=threads)
        assert np.allclose(f, f_ref, rtol=1e-10, atol=1e-12 * np.abs(f_ref).max())
        assert abs(k - k_ref).max() <= 1e-10 * abs(k_ref).max()
        assert np.abs(f - f1).max() <= 1e-13 * np.abs(f1).max()  # only the order of the sums differs
        assert abs(k - k1).max() <= 1e-13 * abs(k1).max()
        assert np.array_equal(f, model.force_and_tangent(x, threads=threads)[0])  # the same bits every call
    # the last element turned inside out, in the last range: the force is NaN, as with one thread
    p = x.reshape(-1, 3).copy()
    a, b, c, d = model.tets[-1]
    n = np.cross(p[c] - p[b], p[d] - p[b])
    n /= np.linalg.norm(n)
    p[a] -= 2 * ((p[a] - p[b]) @ n) * n
    assert np.isnan(model.force_and_tangent(p.ravel(), threads=3)[0]).all()
    assert np.isnan(model.force_and_tangent(p.ravel())[0]).all()
    # the simulator's pass threads follow PARDISO's, one per PASS_MIN_ELEMENTS elements at most,
    # and one where a thread count is set (pipeline workers)
    import numba

    from eelrom.fem.linear_solve import pardiso_available

    tris, tri_chamber = np.zeros((0, 3), int), np.zeros(0, int)
    monkeypatch.setattr(simulator_module, "step_mkl_threads", lambda: 2)
    assert len(model.tets) < simulator_module.PASS_MIN_ELEMENTS
    assert Simulator(model, tris, tri_chamber).pass_threads == 1  # too few elements to share
    monkeypatch.setattr(simulator_module, "PASS_MIN_ELEMENTS", len(model.tets) // 2)
    expected = min(2, numba.config.NUMBA_NUM_THREADS) if pardiso_available() else 1  # SuperLU: no MKL threads
    assert Simulator(model, tris, tri_chamber).pass_threads == expected
    monkeypatch.setattr(simulator_module, "step_mkl_threads", lambda: None)
    assert Simulator(model, tris, tri_chamber).pass_threads == 1


def test_polar_rotations_match_the_svd_polar_factor():
    """Near rotations (Newton-Schulz), far from them (scaled Newton first), scaled, and inverted (identity)."""
    from eelrom.fem.kernels import B, polar_rotations

    rng = np.random.default_rng(4)
    n = 3 * B + 5
    q = Rotation.random(n, random_state=5).as_matrix()
    spread = np.repeat([0.01, 0.2, 1.5], n // 3 + 1)[:n, None, None]
    stretch = np.eye(3) + spread * rng.standard_normal((n, 3, 3))
    f = q @ stretch
    f[::7] *= 1e-8  # element volume weights, as in the nodal rotations
    f[3] = -np.eye(3)  # det < 0
    u, _, vt = np.linalg.svd(f)
    ok = np.linalg.det(f) > 0
    r = polar_rotations(f)
    assert np.abs(r[ok] - (u @ vt)[ok]).max() < 1e-12
    assert np.array_equal(r[~ok], np.broadcast_to(np.eye(3), r[~ok].shape))


def test_nodal_rotations_and_volume_ratio_kernels_match_numpy():
    from eelrom.fem.model import _edge_matrices

    model, _ = cantilever(4, 2, 2)
    rng = np.random.default_rng(2)
    xn = model.nodes @ Rotation.from_rotvec([0.3, 0.2, -1.1]).as_matrix().T + 0.05 * rng.standard_normal(
        model.nodes.shape)
    # numpy: volume-weighted mean deformation gradient per node, then its polar rotation
    f = _edge_matrices(xn, model.tets) @ model.dm_inv * model.volumes[:, None, None]
    fn = np.zeros((model.n_nodes, 3, 3))
    np.add.at(fn, model.tets.ravel(), np.repeat(f, 4, axis=0))
    u, _, vt = np.linalg.svd(fn)
    assert np.abs(model.nodal_rotations(xn.ravel()) - u @ vt).max() < 1e-10
    p = xn[model.tets]
    vol = np.einsum("ij,ij->i", np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]), p[:, 3] - p[:, 0]) / 6
    assert model.min_volume_ratio(xn.ravel()) == pytest.approx((vol / model.volumes).min(), rel=1e-12)
    flipped = xn.copy()
    flipped[model.tets[0, 0]] = 2 * p[0, 1:].mean(axis=0) - p[0, 0]  # mirror one node through its opposite face
    assert model.min_volume_ratio(flipped.ravel()) < 0


def test_cantilever_converges_to_timoshenko():
    p = 1e-3
    exact = timoshenko_tip(p)
    levels = [4, 8, 12, 16, 24]
    ratios = np.array([linear_tip_deflection(*cantilever(4 * n, n, 2), p) / exact for n in levels])
    errors = 1 - ratios
    assert np.all(np.diff(ratios) > 0), ratios  # monotone from below (linear tets are stiff)
    rates = np.log(errors[:-1] / errors[1:]) / np.log(np.array(levels[1:]) / np.array(levels[:-1]))
    print("tip / Timoshenko:", np.round(ratios, 4), "observed rates:", np.round(rates, 2))
    assert rates[:2].min() > 0.9  # close to the expected O(h) in displacement for locking tets
    assert abs(errors[-1]) < 0.03


@pytest.mark.parametrize("rotation", ["polar", "large"])
def test_rigid_motion_gives_zero_internal_force(rotation):
    model, _ = cantilever(6, 2, 2, rotation=rotation)
    q = Rotation.from_rotvec([1.1, -2.0, 0.7]).as_matrix()
    x = (model.nodes @ q.T + np.array([50.0, -20.0, 3.0])).ravel()
    f = model.internal_force(x)
    scale = E * 1.0  # force scale: modulus times a unit area
    assert np.abs(f).max() <= 1e-10 * scale


def test_rotated_loaded_beam_gives_rotated_static_solution():
    model, tip = cantilever(12, 3, 2)
    sim = Simulator(model, np.zeros((0, 3), int), np.zeros(0, int))
    p = 10.0  # tip deflection ~ 0.4 of the length: geometrically nonlinear
    f_tip = np.zeros(model.n_dof)
    f_tip[3 * tip + 1] = -p / len(tip)
    sim.gravity_force = f_tip  # a dead load through the constant-force slot
    x_ref = sim.static_solve(np.zeros(0), tol=1e-11)
    q = Rotation.from_rotvec([0.3, 1.4, -0.8]).as_matrix()
    nodes_r = model.nodes @ q.T
    model_r = CorotationalModel(nodes_r, model.tets, np.full(len(model.tets), E), NU, model.mass, model.fixed_nodes)
    sim_r = Simulator(model_r, np.zeros((0, 3), int), np.zeros(0, int))
    sim_r.gravity_force = (f_tip.reshape(-1, 3) @ q.T).ravel()
    x_rot = sim_r.static_solve(np.zeros(0), tol=1e-11)
    expected = x_ref.reshape(-1, 3) @ q.T
    disp = np.abs(x_ref.reshape(-1, 3) - model.nodes).max()
    assert disp > 0.3  # about a tenth of the length: geometrically nonlinear
    assert np.abs(x_rot.reshape(-1, 3) - expected).max() <= 1e-6 * disp


def test_static_solve_with_pardiso_lu_matches_superlu(monkeypatch):
    """The large-mesh static path (PARDISO LU) gives SuperLU's equilibrium on a nonlinear cantilever."""
    needs_pardiso()
    from eelrom.fem.linear_solve import GeneralLU

    model, tip = cantilever(12, 3, 2)
    f_tip = np.zeros(model.n_dof)
    f_tip[3 * tip + 1] = -10.0 / len(tip)
    xs = {}
    for name, limit in [("superlu", 10**9), ("pardiso", 0)]:
        monkeypatch.setattr(GeneralLU, "SUPERLU_MAX", limit)
        sim = Simulator(model, np.zeros((0, 3), int), np.zeros(0, int))
        sim.gravity_force = f_tip
        xs[name] = sim.static_solve(np.zeros(0), tol=1e-11)
    disp = np.abs(xs["superlu"].reshape(-1, 3) - model.nodes).max()
    assert disp > 0.3
    assert np.abs(xs["pardiso"] - xs["superlu"]).max() <= 1e-8 * disp
    k = model.tangent(xs["superlu"])
    k = k + 0.1 * sp.triu(k, 1)  # nonsymmetric, as with follower loads
    b = np.random.default_rng(6).standard_normal(k.shape[0])
    assert np.linalg.norm(k @ GeneralLU(k).solve(b) - b) <= 1e-10 * np.linalg.norm(b)


def closed_cavity_block():
    """A 3x3x3 block of unit hexes with the centre hex removed: a closed internal cavity."""
    nodes, tets = box_mesh(3, 3, 3, 3.0, 3.0, 3.0)
    centre = nodes[tets].mean(axis=1)
    inside = np.all((centre > 1.0) & (centre < 2.0), axis=1)
    cav_tets = tets[inside]
    tets = tets[~inside]
    faces = np.concatenate([cav_tets[:, [1, 2, 3]], cav_tets[:, [0, 3, 2]], cav_tets[:, [0, 1, 3]], cav_tets[:, [0, 2, 1]]])
    key = np.sort(faces, axis=1)
    _, idx, counts = np.unique(key, axis=0, return_index=True, return_counts=True)
    boundary = faces[idx[counts == 1]]
    from eelrom.fem.robot_mesh import orient_tris_out_of_cavity

    return nodes, tets, orient_tris_out_of_cavity(nodes, tets, boundary)


def test_pressurized_cavity_is_self_equilibrated_and_grows():
    nodes, tets, tris = closed_cavity_block()
    x = nodes.ravel()
    f = pressure_force(x, tris, np.full(len(tris), 5.0), x.size).reshape(-1, 3)
    assert np.abs(f.sum(axis=0)).max() < 1e-12
    assert np.abs(np.cross(nodes, f).sum(axis=0)).max() < 1e-12
    v0 = cavity_volumes(x, tris, np.zeros(len(tris), int), 1)[0]
    assert v0 == pytest.approx(1.0, rel=1e-12)
    # free body (no constraints): the static solve under internal pressure
    model = CorotationalModel(nodes, tets, np.full(len(tets), 1000.0), 0.3, np.full(len(nodes), 1e-3), [])
    sim = Simulator(model, tris, np.zeros(len(tris), int))
    xs = sim.static_solve(np.array([20.0]), tol=1e-10)
    v1 = cavity_volumes(xs, tris, np.zeros(len(tris), int), 1)[0]
    assert v1 > v0 * 1.001
    disp = xs.reshape(-1, 3) - nodes
    assert np.abs(disp.mean(axis=0)).max() < 1e-8 * np.abs(disp).max() + 1e-14  # no net drift


def test_nodal_rotations_and_warped_preconditioner_follow_a_rigid_rotation():

    from eelrom.fem.linear_solve import LinearSolver

    model, _ = cantilever(8, 2, 2, density=1e-3)
    q = Rotation.from_rotvec([0.2, -0.6, 0.8]).as_matrix()
    x_rot = (model.nodes @ q.T).ravel()
    assert np.abs(model.nodal_rotations(x_rot) - q).max() < 1e-12
    free = model.free

    def lhs(x):  # the backward-Euler matrix M + c K(x) on the free DOFs
        k = model.tangent(x)
        return (k * 1e-3 + sp.diags(model.mass_dof[free])).tocsr()

    rhs = np.random.default_rng(0).standard_normal(len(free))
    counts = {}
    for warp in (False, True):
        solver = LinearSolver("pcg", tol=1e-10, refactor_iterations=5, free=free if warp else None)
        solver.solve(lhs(model.nodes.ravel()), rhs, rotations=model.nodal_rotations(model.nodes.ravel()))
        before = (solver.stats.factorizations, solver.stats.cg_iterations)
        # the fixed nodes are rotated too, so K(x_rot) = Q K0 Q^T exactly and the warped factor is exact
        a = lhs(x_rot)
        v = solver.solve(a, rhs, rotations=model.nodal_rotations(x_rot))
        assert np.linalg.norm(a @ v - rhs) <= 1e-10 * np.linalg.norm(rhs) * 1.01
        counts[warp] = (solver.stats.factorizations - before[0], solver.stats.cg_iterations - before[1])
    assert counts[True][0] == 0 and counts[True][1] <= 2  # no refactorization, one or two CG steps
    assert counts[False][0] == 1  # the stale, unrotated factor was not good enough


def test_pinned_beam_conserves_angular_momentum_about_the_pivot_line():
    """A beam pinned at two nodes on the y axis, released from a bent shape: with no external
    moment the implicit step gives H_{n+1} = H_n / (1 + h alpha) exactly for the projected
    tangent (in this test H_0 = 0, so H stays 0); SOFA's R K0 R^T tangent lets the stiffness damping
    and the linearization spin the beam about the pivots."""
    nodes, tets = box_mesh(12, 3, 2, 4.0, 1.0, 0.5)
    pivots = np.flatnonzero(np.isclose(nodes[:, 0], 0) & np.isclose(nodes[:, 2], 0) & (np.isclose(nodes[:, 1], 0)
                                                                                       | np.isclose(nodes[:, 1], 1.0)))
    assert len(pivots) == 2
    mass = np.full(len(nodes), 1e-2)  # h^2 K and M of one order, so roundoff does not hide H
    bend = Rotation.from_rotvec([0.0, 0.3, 0.0])  # bend the posterior half about y, in the x-z plane
    x0 = nodes.copy()
    back = nodes[:, 0] > 2.0
    x0[back] = bend.apply(nodes[back] - [2.0, 0, 0]) + [2.0, 0, 0]
    spin = {}
    for tangent in ("projected", "corotational"):
        model = CorotationalModel(nodes, tets, np.full(len(tets), E), NU, mass, pivots, tangent=tangent)
        sim = Simulator(model, np.zeros((0, 3), int), np.zeros(0, int),
                        Integrator(dt=0.01, rayleigh_mass=0.1, rayleigh_stiffness=0.1, linear_solver="direct"))
        sim.state.x[:] = x0.ravel()
        h_max, scale = 0.0, 0.0
        for _ in range(20):
            s = sim.step(np.zeros(0))
            r, v = s.x.reshape(-1, 3), s.v.reshape(-1, 3)
            h_y = (mass * (r[:, 2] * v[:, 0] - r[:, 0] * v[:, 2])).sum()  # about the y axis through the pivots
            h_max = max(h_max, abs(h_y))
            scale = max(scale, (mass * np.linalg.norm(r, axis=1) * np.linalg.norm(v, axis=1)).sum())
        spin[tangent] = h_max / scale
    print("max |H_y| / sum m |r||v|:", spin)
    assert spin["projected"] < 1e-10
    assert spin["corotational"] > 1e-4


def test_pardiso_cholesky_matches_superlu_and_reuses_its_analysis():
    needs_pardiso()
    from eelrom.fem.linear_solve import PardisoCholesky, factorize

    model, _ = cantilever(8, 2, 2, density=1e-3)

    def lhs(x):  # on the tangent's own pattern, explicit zeros kept (as the simulator builds it)
        a = model.tangent(x).tocsr() * 1e-3
        a.setdiag(a.diagonal() + model.mass_dof[model.free])
        return a

    rhs = np.random.default_rng(3).standard_normal(len(model.free))
    a0 = lhs(model.nodes.ravel())
    chol = PardisoCholesky(a0)
    assert np.abs(chol.solve(rhs) - factorize(a0).solve(rhs)).max() <= 1e-10 * np.abs(factorize(a0).solve(rhs)).max()
    pattern = chol._pattern
    a1 = lhs((model.nodes @ Rotation.from_rotvec([0.1, 0.5, -0.2]).as_matrix().T).ravel())
    chol.refactor(a1)  # same pattern: numerical factorization only
    assert chol._pattern is pattern
    x1 = chol.solve(rhs)
    assert np.linalg.norm(a1 @ x1 - rhs) <= 1e-10 * np.linalg.norm(rhs)
    assert chol._iparm[6] == 0  # no iterative refinement steps were taken (PARDISO's default does two)


def test_pardiso_solvers_after_the_first_do_not_search_for_mkl(monkeypatch):
    needs_pardiso()
    import glob

    from eelrom.fem.linear_solve import pardiso_solver

    monkeypatch.delenv("PYPARDISO_MKL_RT", raising=False)
    pardiso_solver(2)
    assert os.path.isfile(os.environ["PYPARDISO_MKL_RT"])
    searched = []
    monkeypatch.setattr(glob, "glob", lambda *a, **k: searched.append(a) or [])
    pardiso_solver(2)
    assert searched == []


def test_single_precision_factor_preconditions_cg_to_the_double_tolerance():
    needs_pardiso()

    from eelrom.fem.linear_solve import LinearSolver, PardisoCholesky

    model, _ = cantilever(8, 2, 2, density=1e-3)
    a = (model.tangent(model.nodes.ravel()) * 1e-2 + sp.diags(model.mass_dof[model.free])).tocsr()
    rhs = np.random.default_rng(4).standard_normal(len(model.free))
    rel = {}
    for single in (False, True):
        x = PardisoCholesky(a, single=single).solve(rhs)
        assert x.dtype == np.float64
        rel[single] = np.linalg.norm(a @ x - rhs) / np.linalg.norm(rhs)
    assert rel[False] < 1e-12 and 1e-9 < rel[True] < 1e-2  # a float32 factor is a preconditioner, not a solver
    solver = LinearSolver("pcg", tol=1e-10, factorization="pardiso", factor_precision="single")
    x = solver.solve(a, rhs)
    assert np.linalg.norm(a @ x - rhs) <= 1e-10 * np.linalg.norm(rhs)
    assert solver.stats.factorizations == 1 and solver.stats.cg_iterations <= 10


def test_single_precision_factor_falls_back_to_double_where_float32_breaks_down():
    needs_pardiso()

    from eelrom.errors import EelromError
    from eelrom.fem.linear_solve import LinearSolver, PardisoCholesky

    near = np.array([[1.0, 1 - 1e-9], [1 - 1e-9, 1.0]])  # SPD, but singular once rounded to float32
    a = sp.block_diag([near] * 20 + [2 * np.eye(2)] * 20, format="csr")
    with pytest.raises(EelromError, match="not positive definite"):
        PardisoCholesky(a, single=True)
    solver = LinearSolver("pcg", tol=1e-10, factorization="pardiso", factor_precision="single")
    b = np.ones(a.shape[0])
    x = solver.solve(a, b)
    assert not solver.single and np.linalg.norm(a @ x - b) <= 1e-10 * np.linalg.norm(b)


def test_pcg_refactors_when_a_solve_costs_more_than_the_average_since_the_factor():

    from eelrom.fem.linear_solve import LinearSolver

    model, _ = cantilever(8, 2, 2, density=1e-3)
    rhs = np.random.default_rng(0).standard_normal(len(model.free))
    angles = np.linspace(0, 0.6, 13)
    mats = [(model.tangent((model.nodes @ Rotation.from_rotvec([0, 0, t]).as_matrix().T
                            + 0.02 * np.sin(model.nodes) * t).ravel()) * 1e-3
             + sp.diags(model.mass_dof[model.free])).tocsr() for t in angles]
    counts = {}
    for cost in (1.0, 1e6):  # factorizations cheap: refactor often; dear: only when CG fails
        solver = LinearSolver("pcg", tol=1e-10, refactor_iterations=50, factorization="superlu", refactor_cost=cost)
        for a in mats:
            x = solver.solve(a, rhs)
            assert np.linalg.norm(a @ x - rhs) <= 1.01e-10 * np.linalg.norm(rhs)
        counts[cost] = solver.stats.factorizations
    # dear: refactored only when CG ran out of iterations; cheap: whenever a solve got costlier than average
    assert counts[1e6] <= 2 and counts[1.0] >= counts[1e6] + 2, counts


def test_refactor_rule_compares_each_solve_with_its_cycle_average_factorization_included():
    from eelrom.fem.linear_solve import LinearSolver

    solver = LinearSolver("pcg", factorization="superlu", refactor_cost=6.0)
    solver._start_cycle(3)  # factor + 3 polish iterations: 9 so far
    solver._record_cg_cost(10)  # 10 > (9 + 10) / 2: a quickly degrading factor is renewed at once
    assert solver._stale
    solver._start_cycle(3)
    for cost in (2, 3, 4):  # averages 5.5, 4.67, 4.5: each solve is cheaper
        solver._record_cg_cost(cost)
        assert not solver._stale
    solver._record_cg_cost(5)  # 5 > (9 + 2 + 3 + 4 + 5) / 5 = 4.6
    assert solver._stale


def _spd_system(n=30, seed=0):
    """A 2-D Laplacian (n^2 unknowns) plus a positive diagonal spread over two decades, and a right-hand side."""
    rng = np.random.default_rng(seed)
    lap1 = sp.diags([-np.ones(n - 1), 2 * np.ones(n), -np.ones(n - 1)], [-1, 0, 1])
    a = (sp.kronsum(lap1, lap1) + sp.diags(10.0 ** rng.uniform(-2, 0, n * n))).tocsr()
    return a, rng.standard_normal(n * n)


def test_pcg_takes_scipys_cg_iterates_with_a_preconditioner_and_a_start():
    import scipy.sparse.linalg as spla

    from eelrom.fem.linear_solve import pcg

    a, b = _spd_system()
    jacobi = 1.0 / a.diagonal()
    x0 = np.random.default_rng(1).standard_normal(len(b))
    trail = []
    ref, info = spla.cg(a, b, x0=x0.copy(), rtol=1e-10, atol=0.0, maxiter=500, M=sp.diags(jacobi),
                        callback=lambda xk: trail.append(xk.copy()))
    x, iterations, ok = pcg(a, b, x0, lambda r: jacobi * r, 1e-10, 500)
    assert info == 0 and ok and iterations == len(trail) > 20
    assert np.linalg.norm(a @ x - b) <= 1.01e-10 * np.linalg.norm(b)
    assert np.abs(x - ref).max() <= 1e-9 * np.abs(ref).max()
    few, k, ok = pcg(a, b, x0, lambda r: jacobi * r, 1e-10, 7)  # capped: the 7th iterate, not converged
    assert not ok and k == 7 and np.abs(few - trail[6]).max() <= 1e-12 * np.abs(trail[6]).max()


def test_pcg_gives_up_once_its_rate_predicts_more_iterations_than_the_budget():
    from eelrom.fem.linear_solve import factorize, pcg

    a, b = _spd_system()  # unpreconditioned CG needs 68 iterations to 1e-10
    _, full, ok = pcg(a, b, None, None, 1e-10, 500)
    assert ok and full == 68
    x, k, ok = pcg(a, b, None, None, 1e-10, 500, budget=30)
    assert not ok and k == 3  # at its first check, three iterations predict more than 30 to go
    assert np.linalg.norm(a @ x - b) < 0.5 * np.linalg.norm(b)  # it hands back its progress
    _, k, ok = pcg(a, b, None, None, 1e-10, 500, budget=80)  # enough: CG runs to the end as without one
    assert ok and k == full
    _, k, ok = pcg(a, b, None, factorize(a).solve, 1e-10, 500, budget=1)  # an exact preconditioner
    assert ok and k == 1


def test_a_factor_that_fails_at_its_first_reuse_is_not_tried_at_every_solve():
    """Matrices that change beyond what one step-old factor preconditions: each attempt with it gives
    up after three CG iterations (its rate predicts more than a factorization costs), far short of
    ``refactor_iterations``. The solver then refactors outright for 1, 2, 4, 8 solves between
    attempts instead of paying a failed attempt at every solve."""
    from eelrom.fem.linear_solve import LinearSolver

    n, cap = 400, 25
    rng = np.random.default_rng(3)
    lap = sp.diags([-np.ones(n - 1), 2 * np.ones(n), -np.ones(n - 1)], [-1, 0, 1])
    mats = [(lap + sp.diags(10.0 ** rng.uniform(0, 4, n))).tocsr() for _ in range(20)]
    b = rng.standard_normal(n)
    solver = LinearSolver("pcg", tol=1e-10, refactor_iterations=cap, factorization="superlu")
    for a in mats:
        x = solver.solve(a, b)
        assert np.linalg.norm(a @ x - b) <= 1.01e-10 * np.linalg.norm(b)
    # attempts at solves 2, 4, 7 and 12 give up (4 x 3 iterations, then one with the new, exact
    # factor from where each stopped); the other 16 solves are the exact factor's, with no CG
    assert solver.stats.factorizations == 20
    assert solver.stats.cg_iterations == 4 * (3 + 1), solver.stats.cg_iterations
    # slowly changing matrices from then on: within MAX_SKIP solves an attempt succeeds, and the
    # factor is reused from there
    for k in range(2 * solver.MAX_SKIP + 4):
        if k == solver.MAX_SKIP + 2:
            before = solver.stats.factorizations
        solver.solve(mats[0] * (1 + 1e-4 * k), b)
    assert solver.stats.factorizations == before, solver.stats


def test_initial_guess_is_the_galerkin_solution_over_the_recent_velocities():

    model, _ = cantilever(4, 2, 2, density=1e-3)
    sim = Simulator(model, np.zeros((0, 3), int), np.zeros(0, int))
    n = len(model.free)
    a = (model.tangent(model.nodes.ravel()) * 1e-3 + sp.diags(model.mass_dof[model.free])).tocsr()
    rng = np.random.default_rng(5)
    v = rng.standard_normal(n)
    assert sim._initial_guess(a, a @ v, v) is v  # no history yet: the current velocity
    hist = [rng.standard_normal(n) for _ in range(3)]
    for h in hist:
        sim._remember(h)
    exact = 0.3 * hist[0] - 2.0 * hist[2]
    assert np.abs(sim._initial_guess(a, a @ exact, v) - exact).max() < 1e-10 * np.abs(exact).max()
    # otherwise the A-norm error is no larger than that of any combination, e.g. linear extrapolation
    target = rng.standard_normal(n)
    g = sim._initial_guess(a, a @ target, v)

    def err(y):
        return (y - target) @ (a @ (y - target))

    assert err(g) <= err(2 * hist[2] - hist[1]) and err(g) <= err(hist[2])


def test_mkl_openmp_threads_sleep_at_once_even_when_threadpoolctl_starts_them():
    """threadpoolctl's look at MKL starts its OpenMP before any PARDISO call; the blocktime must already be 0."""
    import subprocess

    needs_pardiso()
    script = ("import ctypes\nimport eelrom.fem.linear_solve as ls\nls.pardiso_available()\n"
              "ls.blas_controller('mkl')\n"
              "path = next(l.split()[-1] for l in open('/proc/self/maps') if 'libiomp5' in l)\n"
              "print(ctypes.CDLL(path).kmp_get_blocktime())")
    env = {k: v for k, v in os.environ.items() if k not in ("KMP_BLOCKTIME", "OMP_WAIT_POLICY")}
    out = subprocess.run([sys.executable, "-c", script], env=env, capture_output=True, text=True, check=True)
    assert out.stdout.split()[-1] == "0"  # Intel's default is 200 (ms of spinning after each parallel region)


def test_free_cores_leaves_out_a_core_another_process_holds(monkeypatch):
    import os
    import subprocess
    import sys
    import time

    from eelrom.fem.linear_solve import free_cores, step_mkl_threads

    cpus = sorted(os.sched_getaffinity(0))
    assert 1 <= free_cores() <= len(cpus)
    if len(cpus) < 2:
        pytest.skip("needs two cores")
    spin = subprocess.Popen([sys.executable, "-c", f"import os; os.sched_setaffinity(0, {{{cpus[0]}}})\nwhile True: pass"])
    try:
        time.sleep(0.5)
        assert free_cores(sample=0.3) <= len(cpus) - 1
    finally:
        spin.kill()
    monkeypatch.setenv("MKL_NUM_THREADS", "1")  # a thread count set by the user or a pipeline worker is kept
    assert step_mkl_threads() is None
    monkeypatch.delenv("MKL_NUM_THREADS")
    monkeypatch.delenv("OMP_NUM_THREADS", raising=False)
    assert 1 <= step_mkl_threads() <= len(cpus)
