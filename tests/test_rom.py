"""Reduced-order models against independent references: scipy, cvxpy, PyDMD, python-control, known systems."""

import numpy as np
import pytest
from scipy.signal import cont2discrete

from eelrom.rom import LinearROM, fit_dmdc, fit_era, fit_lopinf, pod_basis, zero_order_hold
from eelrom.rom.ddt import derivative
from eelrom.rom.era import direct_markov, era, okid_markov
from eelrom.rom.lopinf import fit_second_order

RNG = np.random.default_rng(42)


# --------------------------------------------------------------------------- ZOH and basics


@pytest.mark.parametrize("singular", [False, True])
def test_zero_order_hold_matches_scipy(singular):
    a = RNG.standard_normal((5, 5)) - 2 * np.eye(5)
    if singular:
        a = np.zeros((4, 4))
        a[0, 1] = a[2, 3] = 1.0  # two double integrators: singular
    b = RNG.standard_normal((a.shape[0], 2))
    ad, bd = zero_order_hold(a, b, 0.05)
    ref = cont2discrete((a, b, np.eye(a.shape[0]), 0), 0.05, method="zoh")
    assert np.allclose(ad, ref[0], atol=1e-12) and np.allclose(bd, ref[1], atol=1e-12)


def test_simulate_follows_the_difference_equation():
    rom = LinearROM(np.diag([0.5, -0.2]), [[1.0], [2.0]], [[1.0, 1.0]], [[0.5]], 0.1)
    u = np.array([[1.0, 0.0, 0.0, 2.0]])
    y = rom.simulate(u)
    x = np.zeros(2)
    for k in range(4):
        assert y[0, k] == pytest.approx(x.sum() + 0.5 * u[0, k])
        x = rom.A @ x + rom.B[:, 0] * u[0, k]
    mk = rom.markov_parameters(3)
    assert np.allclose(mk[0], rom.D) and np.allclose(mk[2], rom.C @ rom.A @ rom.B)


def test_finite_differences_are_eighth_order():
    errs = []
    for dt in (0.04, 0.02):
        t = np.arange(0, 3, dt)
        q = np.sin(2 * t)[None]
        errs.append(np.abs(derivative(q, dt, 1) - 2 * np.cos(2 * t)).max())
    assert np.log2(errs[0] / errs[1]) > 7.0
    t = np.arange(0, 3, 0.04)
    assert np.abs(derivative(np.sin(2 * t)[None], 0.04, 2) + 4 * np.sin(2 * t)).max() < 1e-6


def test_streamed_pod_equals_dense_svd():
    trials = [RNG.standard_normal((60, 7)) @ RNG.standard_normal((7, 40)) for _ in range(3)]
    basis = pod_basis([lambda t=t: t for t in trials], rank=5, per_trial_rank=40)
    u, s, _ = np.linalg.svd(np.hstack(trials), full_matrices=False)
    assert np.allclose(basis.values, s[:5], rtol=1e-9)
    assert np.allclose(np.abs(np.sum(basis.vectors * u[:, :5], axis=0)), 1.0, atol=1e-9)


def test_incremental_pod_merge_keeps_memory_bounded_and_matches_dense_svd():
    # 8 trials of a rank-6 field: merged one at a time with at most 10 columns kept
    modes = RNG.standard_normal((80, 6))
    trials = [modes @ RNG.standard_normal((6, 30)) for _ in range(8)]
    basis = pod_basis(iter(trials), rank=10, per_trial_rank=30)
    u, s, _ = np.linalg.svd(np.hstack(trials), full_matrices=False)
    assert basis.vectors.shape == (80, 6)  # numerical rank, below the cap
    assert np.allclose(basis.values, s[:6], rtol=1e-9)
    assert np.allclose(basis.vectors.T @ basis.vectors, np.eye(6), atol=1e-9)
    # truncation at every merge: the leading directions of full-rank data are still found
    noisy = [t + 1e-3 * RNG.standard_normal(t.shape) for t in trials]
    capped = pod_basis(noisy, rank=8, per_trial_rank=8)
    u, s, _ = np.linalg.svd(np.hstack(noisy), full_matrices=False)
    assert np.allclose(capped.values[:6], s[:6], rtol=1e-4)
    assert np.allclose(np.abs(np.sum(capped.vectors[:, :6] * u[:, :6], axis=0)), 1.0, atol=1e-6)


# --------------------------------------------------------------------------- LOpInf


def chain(n=4, k=(40.0, 30.0, 20.0, 25.0), c=(0.4, 0.3, 0.2, 0.3)):
    """A fixed-free chain of unit masses: SPD stiffness and damping (tridiagonal)."""
    def tri(v):
        mat = np.zeros((n, n))
        for i in range(n):
            mat[i, i] += v[i]
            if i + 1 < n:
                mat[i, i] += v[i + 1]
                mat[i, i + 1] = mat[i + 1, i] = -v[i + 1]
        return mat

    return tri(k), tri(c)


def chain_data(kmat, dmat, bmat, t_end=20.0, dt=0.005, seed=0, substeps=40):
    """Trajectories of q'' + D q' + K q = B u under smooth random inputs, sampled every dt.

    Integrated exactly (matrix exponential) over ``substeps`` sub-intervals per sample
    with the input at each sub-interval's midpoint, so the samples are those of the
    smooth-input system to O((dt/substeps)^2).
    """
    rng = np.random.default_rng(seed)
    n, m = bmat.shape
    t = np.arange(0, t_end, dt)
    freqs = rng.uniform(0.2, 2.0, (m, 3))
    phases = rng.uniform(0, 2 * np.pi, (m, 3))

    def u_of(tt):
        return np.sum(np.sin(2 * np.pi * freqs[:, :, None] * np.atleast_1d(tt) + phases[:, :, None]), axis=1)

    ac = np.block([[np.zeros((n, n)), np.eye(n)], [-kmat, -dmat]])
    bc = np.vstack([np.zeros((n, m)), bmat])
    h = dt / substeps
    ad, bd = zero_order_hold(ac, bc, h)
    x = np.zeros((2 * n, len(t)))
    state = np.zeros(2 * n)
    for i in range(len(t) - 1):
        mids = u_of(t[i] + h * (np.arange(substeps) + 0.5))
        for j in range(substeps):
            state = ad @ state + bd @ mids[:, j]
        x[:, i + 1] = state
    return t, u_of(t), x[:n], (ac, bc)


def test_lopinf_recovers_a_mass_spring_damper_chain():
    kmat, dmat = chain()
    bmat = np.array([[0.0, 0.0], [1.0, 0.0], [0.0, 0.0], [0.0, 1.0]])
    dt = 0.01
    t, u, q, (ac, bc) = chain_data(kmat, dmat, bmat, dt=dt)
    y = q[[0, 3]]  # observe two masses
    rom = fit_lopinf(q, u, y, dt=dt, r=8, tol=1e-12)
    assert rom.metadata["optimality_residual"] < 1e-9
    # continuous spectrum of the identified model
    ev_true = np.sort_complex(np.linalg.eigvals(ac))
    ev_id = np.sort_complex(np.log(np.linalg.eigvals(rom.A)) / dt)
    assert np.allclose(ev_id, ev_true, rtol=1e-4, atol=1e-4), (ev_id, ev_true)
    # Markov parameters of the discrete ROM against the true system's
    ad, bd = zero_order_hold(ac, bc, dt)
    c_true = np.zeros((2, 8))
    c_true[0, 0] = c_true[1, 3] = 1.0
    true = LinearROM(ad, bd, c_true, np.zeros((2, 2)), dt)
    mk_id, mk_true = rom.markov_parameters(300), true.markov_parameters(300)
    assert np.abs(mk_id - mk_true).max() < 1e-3 * np.abs(mk_true).max()


def test_lopinf_keeps_operators_spd_on_noisy_data():
    kmat, dmat = chain(c=(0.02, 0.01, 0.01, 0.02))  # lightly damped
    bmat = np.array([[0.0], [1.0], [0.0], [0.0]])
    t, u, q, _ = chain_data(kmat, dmat, bmat, t_end=10.0, dt=0.01, seed=3)
    noisy = q + 2e-3 * np.abs(q).max() * np.random.default_rng(1).standard_normal(q.shape)
    qd, qdd = derivative(noisy, 0.01, 1), derivative(noisy, 0.01, 2)
    free = fit_second_order(noisy, qd, qdd, u, constrained=False)
    spd = fit_second_order(noisy, qd, qdd, u, eps=1e-6, tol=1e-10)
    eig_free = np.concatenate([np.linalg.eigvalsh(free.K), np.linalg.eigvalsh(free.D)])
    assert eig_free.min() < 0  # the plain least-squares fit is not a mechanical system
    assert np.linalg.eigvalsh(spd.K).min() >= 1e-6 * (1 - 1e-6)
    assert np.linalg.eigvalsh(spd.D).min() >= 1e-6 * (1 - 1e-6)
    ac = np.block([[np.zeros((4, 4)), np.eye(4)], [-spd.K, -spd.D]])
    assert np.linalg.eigvals(ac).real.max() <= 1e-9  # non-expanding
    assert spd.objective >= free.objective * (1 - 1e-9)


def test_spd_fit_agrees_with_cvxpy():
    import cvxpy as cp
    rng = np.random.default_rng(5)
    k, m, n = 3, 2, 200
    q, qd, u = rng.standard_normal((k, n)), rng.standard_normal((k, n)), rng.standard_normal((m, n))
    kt = np.array([[1.0, 2.5, 0], [2.5, 1.0, 0], [0, 0, 0.5]])  # indefinite: the constraint binds
    bt = rng.standard_normal((k, m))
    qdd = -kt @ q - 0.1 * qd + bt @ u + 0.3 * rng.standard_normal((k, n))
    eps = 1e-3
    ours = fit_second_order(q, qd, qdd, u, eps=eps, tol=1e-12)
    kv, dv, bv = cp.Variable((k, k), symmetric=True), cp.Variable((k, k), symmetric=True), cp.Variable((k, m))
    obj = cp.sum_squares(qdd + dv @ qd + kv @ q - bv @ u)
    prob = cp.Problem(cp.Minimize(obj), [kv - eps * np.eye(k) >> 0, dv - eps * np.eye(k) >> 0])
    prob.solve(solver=cp.CLARABEL, tol_gap_abs=1e-10, tol_gap_rel=1e-10, tol_feas=1e-10)
    assert ours.objective == pytest.approx(prob.value, rel=1e-6)
    assert np.allclose(ours.K, kv.value, atol=1e-4) and np.allclose(ours.B, bv.value, atol=1e-4)
    assert np.linalg.eigvalsh(ours.K).min() == pytest.approx(eps, abs=1e-6)  # active constraint


# --------------------------------------------------------------------------- DMDc


def test_dmdc_agrees_with_pydmd():
    import pydmd
    rng = np.random.default_rng(0)
    n, m, kk, r = 12, 2, 300, 6
    a = np.linalg.qr(rng.standard_normal((n, n)))[0] * 0.95
    b = rng.standard_normal((n, m))
    u = rng.standard_normal((m, kk))
    x = np.zeros((n, kk))
    for i in range(kk - 1):
        x[:, i + 1] = a @ x[:, i] + b @ u[:, i]
    rom = fit_dmdc(x, u, x, r=r, q=n + m, dt=0.01)
    ref = pydmd.DMDc(svd_rank=r, svd_rank_omega=n + m).fit(x, u[:, :-1])
    assert np.allclose(np.sort_complex(np.linalg.eigvals(rom.A)), np.sort_complex(ref.eigs), atol=1e-8)
    # full-space Markov parameters: ours C A^k B with outputs = states (C = Uh); PyDMD's Uh Atilde^k Uh^T B
    uh = ref._svd_modes if hasattr(ref, "_svd_modes") else ref.basis
    at = ref.operator.as_numpy_array
    for k in range(5):
        ours = rom.C @ np.linalg.matrix_power(rom.A, k) @ rom.B
        theirs = uh @ np.linalg.matrix_power(at, k) @ uh.T @ ref.B
        assert np.allclose(ours, theirs, atol=1e-8 * np.abs(theirs).max())


def test_dmdc_default_q_recovers_a_known_system_from_white_noise():
    """The default q (Omega's numerical rank) on full-state data of a known system driven by white noise:
    the ROM at r = n has the system's eigenvalues and Markov parameters to 1e-8."""
    rng = np.random.default_rng(8)
    n, m, kk = 10, 3, 400
    a = np.linalg.qr(rng.standard_normal((n, n)))[0] * np.linspace(0.5, 0.95, n)
    b = rng.standard_normal((n, m))
    u = rng.standard_normal((m, kk))
    x = np.zeros((n, kk))
    for i in range(kk - 1):
        x[:, i + 1] = a @ x[:, i] + b @ u[:, i]
    rom = fit_dmdc(x, u, x, r=n, dt=0.01)
    assert len(rom.metadata["omega_singular_values"]) == n + m
    assert np.allclose(np.sort_complex(np.linalg.eigvals(rom.A)), np.sort_complex(np.linalg.eigvals(a)), atol=1e-8)
    for k in range(20):
        true = np.linalg.matrix_power(a, k) @ b
        assert np.allclose(rom.C @ np.linalg.matrix_power(rom.A, k) @ rom.B, true, atol=1e-8 * np.abs(b).max())


def test_dmdc_clips_q_to_the_rank_of_antagonistic_inputs():
    rng = np.random.default_rng(1)
    n, kk = 10, 200
    w = rng.standard_normal((3, kk))
    u = np.repeat(w, 2, axis=0) * np.tile([1, -1], 3)[:, None]  # rank 3 of 6
    a = np.linalg.qr(rng.standard_normal((n, n)))[0] * 0.9
    b = rng.standard_normal((n, 6))
    x = np.zeros((n, kk))
    for i in range(kk - 1):
        x[:, i + 1] = a @ x[:, i] + b @ u[:, i]
    rom = fit_dmdc(x, u, x[:4], r=4, dt=0.01)
    assert rom.metadata["q_requested"] == kk - 1
    assert rom.metadata["q"] == rom.metadata["omega_rank"] == n + 3  # 6 inputs of rank 3
    assert np.isfinite(rom.A).all() and np.abs(rom.B).max() < 1e6
    # the kept singular values of Omega (from its Gram matrix) are the direct SVD's
    direct = np.linalg.svd(np.vstack([x[:, :-1], u[:, :-1]]), compute_uv=False)[:n + 3]
    assert np.allclose(rom.metadata["omega_singular_values"], direct, rtol=1e-8)


def test_dmdc_in_pod_coordinates_equals_full_state_dmdc():
    # states of a 10-dim system embedded in 400 DOF: a basis spanning them changes nothing
    rng = np.random.default_rng(3)
    n_small, n, kk = 10, 400, 150
    a = np.linalg.qr(rng.standard_normal((n_small, n_small)))[0] * 0.93
    b = rng.standard_normal((n_small, 6))
    embed = np.linalg.qr(rng.standard_normal((n, n_small)))[0]
    xs, us = [], []
    for _ in range(3):
        w = rng.standard_normal((3, kk))
        u = np.repeat(w, 2, axis=0) * np.tile([1, -1], 3)[:, None]
        x = np.zeros((n_small, kk))
        for i in range(kk - 1):
            x[:, i + 1] = a @ x[:, i] + b @ u[:, i]
        xs.append(embed @ x)
        us.append(u)
    ys = [x[:7] for x in xs]
    full = fit_dmdc(xs, us, ys, r=8, dt=0.01)
    basis = pod_basis(xs, rank=50, per_trial_rank=50)
    assert basis.vectors.shape[1] == n_small
    proj = fit_dmdc([lambda x=x: x for x in xs], us, ys, r=8, basis=basis, dt=0.01)
    assert proj.metadata["projection_rank"] == n_small and full.metadata["projection_rank"] == n
    assert np.allclose(np.sort_complex(np.linalg.eigvals(proj.A)), np.sort_complex(np.linalg.eigvals(full.A)),
                       atol=1e-8)
    for k in range(4):  # Markov parameters are basis-independent
        assert np.allclose(proj.C @ np.linalg.matrix_power(proj.A, k) @ proj.B,
                           full.C @ np.linalg.matrix_power(full.A, k) @ full.B, atol=1e-7)


def test_dmdc_with_delay_or_velocity_snapshots_recovers_a_second_order_chain():
    # positions of a mass-spring-damper chain are not a Markov state; [q_k; q_{k-1}] is
    k_mat, d_mat = chain()
    n = len(k_mat)
    ac = np.block([[np.zeros((n, n)), np.eye(n)], [-k_mat, -d_mat]])
    bc = np.vstack([np.zeros((n, 2)), np.eye(n)[:, [0, 3]]])
    ad, bd = zero_order_hold(ac, bc, 0.01)
    rng = np.random.default_rng(4)
    u = np.repeat(rng.standard_normal((2, 150)), 8, axis=1)  # piecewise-constant forces
    x = np.zeros((2 * n, u.shape[1]))
    for i in range(u.shape[1] - 1):
        x[:, i + 1] = ad @ x[:, i] + bd @ u[:, i]
    q = x[:n]
    true = np.sort_complex(np.linalg.eigvals(ad))
    errors = {}
    for snap, r in (("delay", 2 * n), ("velocity", 2 * n), ("positions", n)):
        rom = fit_dmdc(q, u, q, r=r, snapshots=snap, q=r + 2, dt=0.01)
        assert rom.metadata["snapshots"] == snap and rom.metadata["projection_rank"] == n
        if r == 2 * n:  # the chain's 8 eigenvalues (delay: approximately, since C B_d != 0 couples u_{k-1})
            assert np.abs(np.sort_complex(np.linalg.eigvals(rom.A)) - true).max() < 5e-3
        errors[snap] = np.linalg.norm(rom.simulate(u) - q) / np.linalg.norm(q)
    # [q; dq/dt] and [q_k; q_{k-1}] determine the chain's state (up to the finite difference and the
    # C B_d u_{k-1} coupling), so their ROMs predict it to a small error; positions alone are not a
    # state of a second-order system, and no linear map of q_k predicts q_{k+1}'s response to u:
    # an error near 1, that of predicting zero
    assert errors["delay"] < 0.1 and errors["velocity"] < 0.1 and errors["positions"] > 0.5
    with pytest.raises(ValueError, match="snapshots"):
        fit_dmdc(q, u, q, r=2, snapshots="accel", dt=0.01)


def test_dmdc_refuses_impossible_r():
    x = np.random.default_rng(0).standard_normal((3, 50))
    with pytest.raises(ValueError, match="exceeds the rank"):
        fit_dmdc(x, np.ones((1, 50)), x, r=5, dt=0.01)


# --------------------------------------------------------------------------- ERA / OKID


def random_system(r=4, m=3, p=4, seed=2):
    rng = np.random.default_rng(seed)
    poles = rng.uniform(0.5, 0.95, r // 2) * np.exp(1j * rng.uniform(0.2, 1.2, r // 2))
    blocks = [np.array([[z.real, -z.imag], [z.imag, z.real]]) for z in poles]
    t = rng.standard_normal((r, r))
    a = t @ np.block([[blocks[0], np.zeros((2, 2))], [np.zeros((2, 2)), blocks[1]]]) @ np.linalg.inv(t)
    return LinearROM(a, rng.standard_normal((r, m)), rng.standard_normal((p, r)), 0.1 * rng.standard_normal((p, m)), 0.01)


def test_era_matches_python_control_on_exact_markov_parameters():
    import control
    sys = random_system()
    mk = sys.markov_parameters(41)  # (N, p, m)
    ours = era(mk, 4, 20, 0.01)
    # dt=True: no unit-area impulse scaling (python-control would scale B by dt otherwise)
    ref, _ = control.eigensys_realization(mk.transpose(1, 2, 0), 4, m=20, n=20, dt=True)
    ev_ref = np.sort_complex(np.linalg.eigvals(ref.A))
    assert np.allclose(np.sort_complex(np.linalg.eigvals(ours.A)), ev_ref, atol=1e-8)
    ref_rom = LinearROM(ref.A, ref.B, ref.C, ref.D, 0.01)
    assert np.allclose(ours.markov_parameters(30), ref_rom.markov_parameters(30), atol=1e-8)
    assert np.allclose(ours.markov_parameters(30), sys.markov_parameters(30), atol=1e-8)


def test_okid_era_recovers_a_mimo_system_from_random_inputs():
    sys = random_system()
    rng = np.random.default_rng(7)
    trials_u = [rng.standard_normal((3, 400)) for _ in range(2)]
    trials_y = [sys.simulate(u) for u in trials_u]
    mk = okid_markov(trials_u, trials_y, 60, order=8)
    assert np.allclose(mk, sys.markov_parameters(60), atol=1e-8)
    rom = fit_era(trials_u, trials_y, r=4, dt=0.01, hankel_size=20, order=8)
    assert np.allclose(np.sort_complex(np.linalg.eigvals(rom.A)), np.sort_complex(np.linalg.eigvals(sys.A)), atol=1e-7)
    u_new = rng.standard_normal((3, 200))
    assert np.allclose(rom.simulate(u_new), sys.simulate(u_new), atol=1e-7)


def test_era_with_six_antagonistic_inputs_reproduces_the_outputs():
    sys3 = random_system(seed=4)
    t6 = np.zeros((6, 3))
    for j in range(3):
        t6[2 * j, j], t6[2 * j + 1, j] = 1.0, -1.0
    rng = np.random.default_rng(3)
    w = rng.standard_normal((3, 500))
    u6 = t6 @ w
    y = sys3.simulate(w)
    rom = fit_era(u6, y, r=4, dt=0.01, hankel_size=30, order=8, markov="okid")
    assert rom.B.shape == (4, 6) and rom.D.shape == (4, 6)
    w_new = rng.standard_normal((3, 300))
    assert np.allclose(rom.simulate(t6 @ w_new), sys3.simulate(w_new), atol=1e-7)
    # the paper's direct estimate is kept as an option (it is not OKID: no exactness claimed)
    direct = fit_era(u6, y, r=4, dt=0.01, hankel_size=30, markov="direct")
    assert direct.metadata["markov"] == "direct" and np.isfinite(direct.A).all()


def test_direct_markov_estimate_is_exact_for_one_input():
    """With one input the block-Toeplitz input matrix of the paper's Y U^+ is square and invertible
    (u_0 != 0), so the estimate is the system's impulse response: closed form C A^(k-1) B."""
    sys = random_system(m=1)
    u = np.random.default_rng(5).standard_normal((1, 120))
    mk = direct_markov(u, sys.simulate(u), 60)
    assert np.allclose(mk, sys.markov_parameters(60), atol=1e-9)


def known_mimo_system(seed=0):
    """A stable 6-state, 3-input, 4-output system with real and complex poles (|z| <= 0.95)."""
    rng = np.random.default_rng(seed)
    blocks = [np.array([[0.9 * np.cos(0.3), -0.9 * np.sin(0.3)], [0.9 * np.sin(0.3), 0.9 * np.cos(0.3)]]),
              np.diag([0.95, -0.5]), np.diag([0.7, 0.2])]
    a = np.zeros((6, 6))
    for k, b in enumerate(blocks):
        a[2 * k:2 * k + 2, 2 * k:2 * k + 2] = b
    t = np.linalg.qr(rng.standard_normal((6, 6)))[0]
    return LinearROM(t @ a @ t.T, rng.standard_normal((6, 3)), rng.standard_normal((4, 6)), np.zeros((4, 3)), 0.01)


def test_era_default_recovers_a_known_mimo_system_from_white_noise():
    """fit_era's default on 800 samples of white noise: the true Markov parameters to 1e-8 (the direct
    Y U^+ estimate, which the default must not take, is about 90% off)."""
    sys = known_mimo_system()
    u = np.random.default_rng(1).standard_normal((3, 800))
    rom = fit_era(u, sys.simulate(u), r=6, dt=0.01)
    assert rom.metadata["markov"] == "okid"
    true = sys.markov_parameters(100)
    assert np.abs(rom.markov_parameters(100) - true).max() < 1e-8 * np.abs(true).max()
    direct = fit_era(u, sys.simulate(u), r=6, dt=0.01, markov="direct")
    assert np.abs(direct.markov_parameters(100) - true).max() > 0.1 * np.abs(true).max()


def test_era_default_recovers_a_known_system_from_antagonistic_six_chamber_noise():
    sys = known_mimo_system(3)
    t6 = np.zeros((6, 3))
    for j in range(3):
        t6[2 * j, j], t6[2 * j + 1, j] = 1.0, -1.0
    rng = np.random.default_rng(2)
    w = rng.standard_normal((3, 800))
    rom = fit_era(t6 @ w, sys.simulate(w), r=6, dt=0.01)
    assert rom.B.shape == (6, 6) and rom.metadata["markov"] == "okid"
    w_new = rng.standard_normal((3, 300))
    y_new = sys.simulate(w_new)
    assert np.linalg.norm(rom.simulate(t6 @ w_new) - y_new) < 1e-8 * np.linalg.norm(y_new)


def test_era_markov_auto_keeps_the_candidate_that_reproduces_the_training_data(monkeypatch):
    """'auto' fits the direct (one trial) and the OKID estimate and keeps the realization with the
    smaller training output error, recomputed; an unstable one only if both are."""
    import eelrom.rom.era as era_module

    sys = random_system(r=4, m=1, seed=5)
    t = np.arange(600) * 0.01
    u = np.sin(2 * np.pi * 1.0 * t)[None]  # one sinusoid: not persistently exciting, as the study's trials
    y = sys.simulate(u)
    rom = fit_era(u, y, r=2, dt=0.01, hankel_size=100)
    ev = rom.metadata["markov_evidence"]
    assert set(ev) == {"direct", "okid"}
    for name in ev:
        cand = fit_era(u, y, r=2, dt=0.01, hankel_size=100, markov=name)
        err = np.linalg.norm(y - cand.simulate(u)) / np.linalg.norm(y)
        assert ev[name]["training_error"] == pytest.approx(err, rel=1e-9)
    stable = [n for n in ev if ev[n]["spectral_radius"] <= era_module.STABLE_RADIUS] or list(ev)
    assert rom.metadata["markov"] == min(stable, key=lambda n: ev[n]["training_error"])
    assert (rom.metadata["markov"], ev["direct"]["spectral_radius"], ev["okid"]["spectral_radius"]) == (
        "direct", pytest.approx(0.880, abs=1e-3), pytest.approx(0.989, abs=1e-3))
    # a candidate above the radius limit is passed over while another is below it, however well it fits
    monkeypatch.setattr(era_module, "_output_error", lambda r, us, ys: 0.0 if r.metadata["markov"] == "okid" else 1.0)
    assert fit_era(u, y, r=2, dt=0.01, hankel_size=100).metadata["markov"] == "okid"
    monkeypatch.setattr(era_module, "STABLE_RADIUS", 0.93)
    assert fit_era(u, y, r=2, dt=0.01, hankel_size=100).metadata["markov"] == "direct"
    monkeypatch.setattr(era_module, "STABLE_RADIUS", 0.5)  # both above: the error decides again
    assert fit_era(u, y, r=2, dt=0.01, hankel_size=100).metadata["markov"] == "okid"
    monkeypatch.undo()
    # several trials: only OKID pools them
    two = [u, np.sin(2 * np.pi * 0.5 * t)[None]]
    pooled = fit_era(two, [sys.simulate(x) for x in two], r=2, dt=0.01, hankel_size=100)
    assert pooled.metadata["markov"] == "okid" and set(pooled.metadata["markov_evidence"]) == {"okid"}


def test_era_refuses_impossible_requests():
    sys = random_system()
    u = np.random.default_rng(0).standard_normal((3, 40))
    with pytest.raises(ValueError, match="exceeds what a Hankel size"):
        fit_era(u, sys.simulate(u), r=200, dt=0.01)
    with pytest.raises(ValueError, match="one trial"):
        fit_era([u, u], [sys.simulate(u)] * 2, r=2, dt=0.01, markov="direct")


def test_a_rom_saved_to_npz_loads_back_with_its_metadata(tmp_path):
    import doctest

    import eelrom.rom.base as base
    from eelrom.rom.base import LinearROM

    rng = np.random.default_rng(3)
    rom = LinearROM(A=rng.standard_normal((4, 4)), B=rng.standard_normal((4, 2)), C=rng.standard_normal((3, 4)),
                    D=np.zeros((3, 2)), dt=0.01, method="lopinf",
                    metadata={"trials": [40, 17], "residual": np.float64(1e-3), "shape": np.array([4, 2])})
    path = rom.save(tmp_path / "rom")
    assert path.name == "rom.npz"
    back = LinearROM.load(path)
    for k, v in rom.arrays().items():
        assert np.array_equal(getattr(back, k), v)
    assert (back.dt, back.method) == (0.01, "lopinf")
    assert back.metadata == {"trials": [40, 17], "residual": 1e-3, "shape": [4, 2]}
    run = doctest.testmod(base)
    assert run.attempted >= 3 and run.failed == 0
