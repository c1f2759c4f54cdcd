"""The box-QP active-set solver against cvxpy (Clarabel) and DAQP on the same problems."""

import numpy as np
import pytest

from eelrom.control.boxqp import BoxQP
from eelrom.errors import EelromError


def problem(n=60, seed=0, spread=3.0):
    """A dense SPD Hessian that is not an M-matrix, and a gradient that pushes many variables to a bound."""
    rng = np.random.default_rng(seed)
    m = rng.standard_normal((n, n))
    h = m @ m.T / n + 0.05 * np.eye(n)
    f = spread * rng.standard_normal(n)
    lo = -rng.uniform(0.2, 1.0, n)
    hi = rng.uniform(0.2, 1.0, n)
    return h, f, lo, hi


def cvxpy_box(h, f, lo, hi):
    import cvxpy as cp
    x = cp.Variable(len(f))
    prob = cp.Problem(cp.Minimize(0.5 * cp.quad_form(x, cp.psd_wrap(h)) + f @ x), [x >= lo, x <= hi])
    prob.solve(solver=cp.CLARABEL, tol_gap_abs=1e-12, tol_gap_rel=1e-12, tol_feas=1e-12)
    return x.value, prob.value


@pytest.mark.parametrize("method", ["active-set", "daqp"])
@pytest.mark.parametrize("spread", [1e-3, 3.0, 100.0])  # none, some, nearly all bounds active
def test_cold_solve_matches_cvxpy(spread, method):
    h, f, lo, hi = problem(spread=spread)
    qp = BoxQP(h, lo, hi, method=method)
    res = qp.solve(f)
    x, s = res.x, res.active
    ref, value = cvxpy_box(h, f, lo, hi)
    assert 0.5 * x @ h @ x + f @ x == pytest.approx(value, rel=1e-8, abs=1e-10)
    assert np.allclose(x, ref, atol=1e-6)
    assert (x >= lo).all() and (x <= hi).all()
    assert np.array_equal(x[s == 1], hi[s == 1]) and np.array_equal(x[s == -1], lo[s == -1])
    active = np.count_nonzero(s)
    assert {1e-3: active == 0, 3.0: 0 < active < len(f), 100.0: active > 0.9 * len(f)}[spread]
    assert qp.fallbacks == 0


def test_any_guess_gives_the_same_optimum_and_a_good_guess_saves_iterations():
    h, f, lo, hi = problem(seed=4)
    qp = BoxQP(h, lo, hi)
    res = qp.solve(f)
    x0, s0 = res.x, res.active
    cold = qp.iterations
    rng = np.random.default_rng(9)
    for guess in (np.ones(len(f), np.int8), rng.integers(-1, 2, len(f)).astype(np.int8)):
        res = qp.solve(f, guess)
        x, s = res.x, res.active
        assert np.allclose(x, x0, atol=1e-10) and np.array_equal(s, s0)
    before = qp.iterations
    qp.solve(f + 1e-3, s0)  # a nearby problem from the old optimum's set
    assert qp.iterations - before == 1 < cold


def test_falls_back_to_daqp_when_the_active_set_method_does_not_converge():
    h, f, lo, hi = problem(seed=2)
    qp = BoxQP(h, lo, hi, max_iter=1)
    res = qp.solve(f)
    x = res.x
    import daqp
    ref, _, flag, _ = daqp.solve(h, f, np.zeros((0, len(f))), hi, lo)
    assert flag == 1 and qp.fallbacks == 1 and res.method == "daqp"
    assert np.allclose(x, ref, atol=1e-9)


def test_a_warm_start_that_does_not_converge_is_retried_cold_before_daqp():
    # diagonal H: the cold guess (the unconstrained optimum's violated bounds) is the optimum's
    # active set, found in one iteration; a guess of every bound at hi needs two
    rng = np.random.default_rng(5)
    d, f = rng.uniform(0.5, 2.0, 40), 3.0 * rng.standard_normal(40)
    lo, hi = -np.ones(40), np.ones(40)
    qp = BoxQP(np.diag(d), lo, hi, max_iter=1)
    res = qp.solve(f, np.ones(40, np.int8))
    x = res.x
    assert qp.restarts == 1 and qp.fallbacks == 0 and qp.iterations == 2
    assert np.allclose(x, np.clip(-f / d, lo, hi), rtol=0, atol=1e-14)
    qp.active_set.restart = False
    x = qp.solve(f, np.ones(40, np.int8)).x
    assert qp.restarts == 1 and qp.fallbacks == 1
    assert np.allclose(x, np.clip(-f / d, lo, hi), rtol=0, atol=1e-9)


def test_with_daqp_first_a_daqp_failure_goes_to_the_active_set_method(monkeypatch):
    h, f, lo, hi = problem(seed=3)
    ref = BoxQP(h, lo, hi).solve(f)
    x_ref, s_ref = ref.x, ref.active
    qp = BoxQP(h, lo, hi, method="daqp")
    monkeypatch.setattr(qp.daqp, "solve", lambda f, active=None: None)
    res = qp.solve(f)
    x, s = res.x, res.active
    assert qp.fallbacks == 1 and qp.iterations > 0 and res.method == "active-set" and res.iterations == qp.iterations
    assert np.allclose(x, x_ref, atol=1e-10) and np.array_equal(s, s_ref)


def test_a_singular_hessian_is_refused():
    h = np.diag([1.0, 0.0, 2.0])
    with pytest.raises(EelromError, match="not positive definite"):
        BoxQP(h, -1, 1)
