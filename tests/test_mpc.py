"""The MPC QP against cvxpy (Clarabel) on the same problem, with and without saturation."""

import numpy as np
import pytest

from eelrom.control import MPC, antagonistic_map
from eelrom.rom import LinearROM


def rom_fixture(seed=0, r=6, p=8, feedthrough=False):
    rng = np.random.default_rng(seed)
    a = np.linalg.qr(rng.standard_normal((r, r)))[0] * 0.97
    b = rng.standard_normal((r, 6))
    c = rng.standard_normal((p, r))
    d = 0.1 * rng.standard_normal((p, 6)) if feedthrough else np.zeros((p, 6))
    if feedthrough == "deficient":  # like ERA's D: u_T reaches y_T through one channel only
        d[:, 2:] = 0.0
    return LinearROM(a, b, c, d, 0.01)


def cvxpy_mpc(rom, horizon, w_y, c_u, c_du, u_max, x0, yref, u_prev):
    """The study's formulation: states as variables, antagonistic coupling as equalities."""
    import cvxpy as cp
    tu = horizon + 1 if np.abs(rom.D).max() > 0 else horizon
    u = cp.Variable((rom.m, tu))
    x = cp.Variable((rom.r, horizon + 1))
    cons = [x[:, 0] == x0, cp.abs(u) <= u_max]
    cons += [u[2 * j + 1, :] == -u[2 * j, :] for j in range(3)]
    cost = 0
    for i in range(horizon):
        cons.append(x[:, i + 1] == rom.A @ x[:, i] + rom.B @ u[:, i])
        prev = u_prev if i == 0 else u[:, i - 1]
        cost += c_u * cp.sum_squares(u[:, i]) + c_du * cp.sum_squares(u[:, i] - prev)
        nxt = u[:, i + 1] if i + 1 < tu else np.zeros(rom.m)
        cost += cp.sum(cp.multiply(w_y, cp.square(rom.C @ x[:, i + 1] + rom.D @ nxt - yref[:, i])))
    if tu > horizon:  # u_T enters y_T through D and is penalized like every input
        cost += c_u * cp.sum_squares(u[:, horizon])
    prob = cp.Problem(cp.Minimize(cost), cons)
    prob.solve(solver=cp.CLARABEL, tol_gap_abs=1e-12, tol_gap_rel=1e-12, tol_feas=1e-12)
    return prob.value, u.value


@pytest.mark.parametrize("feedthrough", [False, True, "deficient"])
@pytest.mark.parametrize("u_max, saturating", [(1e3, False), (0.05, True)])
def test_solve_matches_cvxpy(feedthrough, u_max, saturating):
    rom = rom_fixture(feedthrough=feedthrough)
    rng = np.random.default_rng(1)
    horizon = 15
    w_y = np.abs(rng.standard_normal(rom.p)) + 0.1
    x0 = rng.standard_normal(rom.r)
    yref = 3 * rng.standard_normal((rom.p, horizon))
    u_prev = antagonistic_map(6) @ (0.01 * rng.standard_normal(3))
    mpc = MPC(rom, horizon=horizon, output_weights=w_y, input_weight=0.5, rate_weight=0.7, u_max=u_max)
    u = mpc.solve(x0, yref, u_prev)
    assert u.shape == (6, horizon) and mpc.stats.failures == 0
    assert np.array_equal(u[1::2], -u[0::2])  # coupling exact
    assert np.abs(u).max() <= u_max  # bounds exact
    ref_value, ref_u = cvxpy_mpc(rom, horizon, w_y, 0.5, 0.7, u_max, x0, yref, u_prev)
    ours = mpc.objective(mpc.last_full, x0, yref, u_prev)
    assert ours == pytest.approx(ref_value, rel=1e-6)
    assert (np.abs(np.abs(u) - u_max) < 1e-9).any() == saturating
    assert np.allclose(u, ref_u[:, :horizon], atol=1e-5 * max(1.0, np.abs(ref_u).max()))


def test_gradient_is_linear_in_the_data_and_matches_finite_differences():
    rom = rom_fixture(seed=3)
    rng = np.random.default_rng(0)
    mpc = MPC(rom, horizon=8, output_weights=np.ones(rom.p), input_weight=0.2, rate_weight=0.3, u_max=1e3)
    x0, yref, u_prev = rng.standard_normal(rom.r), rng.standard_normal((rom.p, 8)), np.zeros(6)
    w = rng.standard_normal(mpc.H.shape[0])
    u = antagonistic_map(6) @ w.reshape(8, 3).T

    def cost(wv):
        return mpc.objective(antagonistic_map(6) @ wv.reshape(8, 3).T, x0, yref, u_prev)

    grad_qp = mpc.H @ w + mpc.gradient(x0, yref, u_prev)
    eps = 1e-6
    fd = np.array([(cost(w + eps * e) - cost(w - eps * e)) / (2 * eps) for e in np.eye(len(w))])
    assert np.allclose(grad_qp, fd, rtol=1e-6, atol=1e-6)
    assert np.isfinite(cost(w)) and u.shape == (6, 8)


def test_do_nothing_reference_gives_zero_plan():
    rom = rom_fixture()
    mpc = MPC(rom, horizon=10, output_weights=np.ones(rom.p), input_weight=1.0, rate_weight=1.0, u_max=1.0)
    u = mpc.solve(np.zeros(rom.r), np.zeros((rom.p, 10)), np.zeros(6))
    assert np.abs(u).max() < 1e-12


def test_an_unstable_rom_over_a_long_horizon_is_refused_clearly():
    from eelrom.errors import EelromError

    rom = LinearROM(np.diag([1.3, 0.5]), np.ones((2, 6)), np.ones((4, 2)), np.zeros((4, 6)), 0.01)
    with pytest.raises(EelromError, match="spectral radius is 1.3"):
        MPC(rom, horizon=400, output_weights=np.ones(4), input_weight=1.0, rate_weight=1.0, u_max=1.0)
    MPC(rom, horizon=10, output_weights=np.ones(4), input_weight=1.0, rate_weight=1.0, u_max=1.0)  # short: fine


def test_a_failed_solve_applies_the_previous_plan_shifted_and_is_counted(monkeypatch):
    from eelrom.control.boxqp import BoxQP
    from eelrom.errors import QPFailed
    from eelrom.control import Controller
    from eelrom.control.loop import LinearPlant, run_loop

    rom = rom_fixture()
    mpc = MPC(rom, horizon=6, output_weights=np.ones(rom.p), input_weight=0.5, rate_weight=0.5, u_max=0.3)
    rng = np.random.default_rng(2)
    yref = rng.standard_normal((rom.p, 6))
    first = mpc.solve(np.zeros(rom.r), yref, np.zeros(6)).copy()
    solve = BoxQP.solve

    def fail(self, f, active=None):
        raise QPFailed("neither method solved it")

    monkeypatch.setattr(BoxQP, "solve", fail)
    second = mpc.solve(rng.standard_normal(rom.r), yref, first[:, 0])
    assert mpc.stats.failures == 1
    assert np.array_equal(second[:, :-1], first[:, 1:]) and np.array_equal(second[:, -1], first[:, -1])
    monkeypatch.setattr(BoxQP, "solve", solve)
    log = run_loop(LinearPlant(rom), Controller(mpc, np.zeros((rom.r, rom.p)), np.zeros((rom.p, 20))), 8)
    assert log.status.all() and mpc.stats.failures == 1  # solving again once the solver works


@pytest.mark.parametrize("feedthrough", [False, True, "deficient"])
@pytest.mark.parametrize("antagonistic", [True, False])
@pytest.mark.parametrize("horizon", [1, 2, 40, 300])
@pytest.mark.parametrize("weights", [(0.3, 0.7), (1e-3, 0.7), (0.3, 0.0)])
def test_riccati_recursion_gives_the_dense_unconstrained_optimum(feedthrough, antagonistic, horizon, weights):
    """``-H^-1 f`` by the Riccati recursion on the model equals a dense solve with the assembled H."""
    from eelrom.control.riccati import RiccatiPlan

    rom = rom_fixture(seed=5, feedthrough=feedthrough)
    c_u, c_du = weights
    mpc = MPC(rom, horizon=horizon, output_weights=np.linspace(0.0, 1.0, rom.p), input_weight=c_u,
              rate_weight=c_du, u_max=1.0, antagonistic=antagonistic)
    g = mpc.input_map
    lq = RiccatiPlan(rom.A, rom.B @ g, rom.C, rom.D @ g, mpc.w_y, g.T @ g, c_u, c_du, horizon, mpc.has_d)
    f = np.random.default_rng(6).standard_normal(mpc.H.shape[0])
    dense = -np.linalg.solve(mpc.H, f)
    np.testing.assert_allclose(lq.solve(f), dense, rtol=0, atol=1e-9 * np.abs(dense).max())
    assert (mpc.qp.unconstrained == mpc.qp._dense_unconstrained) == (mpc.H.nbytes <= MPC.DENSE_H_BYTES)
    assert mpc.qp.method == ("daqp" if mpc.H.shape[0] <= MPC.DAQP_MAX_VARIABLES else "active-set")


@pytest.mark.parametrize("feedthrough", [False, True])
@pytest.mark.parametrize("antagonistic", [True, False])
@pytest.mark.parametrize("horizon", [1, 2, 40, 300])
def test_hessian_product_through_the_model_equals_the_dense_hessian(feedthrough, antagonistic, horizon):
    """The QP's H v by forward simulation and adjoint recursion equals the assembled H times v."""
    rom = rom_fixture(seed=3, feedthrough=feedthrough)
    mpc = MPC(rom, horizon=horizon, output_weights=np.linspace(0.0, 1.0, rom.p), input_weight=0.3,
              rate_weight=0.7, u_max=1.0, antagonistic=antagonistic)
    assert (mpc.qp.hmul == mpc.hessian_product) == (mpc.H.nbytes > MPC.DENSE_H_BYTES)
    v = np.random.default_rng(4).standard_normal((mpc.H.shape[0], 3))
    for col in v.T:
        dense = mpc.H @ col
        np.testing.assert_allclose(mpc.hessian_product(col), dense, rtol=0, atol=1e-12 * np.abs(dense).max())
