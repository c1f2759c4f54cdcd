"""Observers and estimation laws against their defining properties."""

import numpy as np
import pytest

from eelrom.errors import EelromError
from eelrom.estimation import closed_loop, default_poles, kalman_gain, luenberger_gain, open_loop, relative_error
from eelrom.rom import LinearROM, zero_order_hold


def position_observed_model(seed=0):
    """10 states ([q; q'] of a 5-DOF mechanical system), 40 outputs that see positions only."""
    rng = np.random.default_rng(seed)
    k = 5
    m = rng.standard_normal((k, k))
    kk = m @ m.T + 5 * np.eye(k)
    dd = 0.1 * np.eye(k)
    ac = np.block([[np.zeros((k, k)), np.eye(k)], [-kk, -dd]])
    bc = np.vstack([np.zeros((k, 3)), rng.standard_normal((k, 3))])
    ad, bd = zero_order_hold(ac, bc, 0.01)
    c = np.hstack([rng.standard_normal((40, k)), np.zeros((40, k))])
    return LinearROM(ad, bd, c, np.zeros((40, 3)), 0.01)


def test_luenberger_places_poles_with_many_outputs_that_see_positions_only():
    rom = position_observed_model()
    gain = luenberger_gain(rom)
    assert gain.shape == (10, 40)
    placed = np.sort(np.linalg.eigvals(rom.A - gain @ rom.C).real)
    assert np.allclose(placed, default_poles(10), atol=1e-6)
    assert np.allclose(default_poles(10)[[0, -1]], [-0.5, 0.5])
    # the observer error decays at the slowest placed rate, |0.5|^k
    e = np.random.default_rng(1).standard_normal(10)
    norms = []
    for _ in range(60):
        e = (rom.A - gain @ rom.C) @ e
        norms.append(np.linalg.norm(e))
    rate = np.exp(np.polyfit(np.arange(40, 60), np.log(norms[40:]), 1)[0])
    assert rate == pytest.approx(0.5, rel=0.02)


def test_luenberger_with_rank_deficient_c_and_unplaceable_poles():
    rng = np.random.default_rng(3)
    a = np.linalg.qr(rng.standard_normal((6, 6)))[0] * 0.9
    c = rng.standard_normal((40, 2)) @ rng.standard_normal((2, 6))  # 40 outputs, rank 2
    rank2 = LinearROM(a, np.ones((6, 1)), c, np.zeros((40, 1)), 0.01)
    gain = luenberger_gain(rank2)  # observable through the dynamics
    assert np.allclose(np.sort(np.linalg.eigvals(rank2.A - gain @ rank2.C).real), default_poles(6), atol=1e-6)
    blind = LinearROM(np.diag([0.9, 0.8]), np.ones((2, 1)), [[1.0, 0.0]], [[0.0]], 0.01)  # state 2 unobservable
    with pytest.raises(EelromError, match="cannot be placed"):
        luenberger_gain(blind, poles=[0.1, 0.2])


def test_a_placed_gain_is_remembered_bit_for_bit_and_handed_out_as_a_copy(monkeypatch):
    from eelrom.estimation import observer

    calls = []
    place = observer.place_poles
    monkeypatch.setattr(observer, "place_poles", lambda *a, **k: calls.append(1) or place(*a, **k))
    monkeypatch.setattr(observer, "_GAINS", {})
    rom = position_observed_model(seed=4)
    expected = observer._place_observer_poles(rom.A, rom.C, default_poles(10), 1e-6)
    first = luenberger_gain(rom)
    first[:] = 0.0  # the caller's copy, not the remembered gain
    again = luenberger_gain(LinearROM(rom.A.copy(), rom.B, rom.C.copy(), rom.D, rom.dt))
    assert len(calls) == 2
    assert np.array_equal(again, expected)
    other = luenberger_gain(rom, default_poles(10, -0.4, 0.4))  # other poles: placed anew
    assert len(calls) == 3
    assert np.allclose(np.sort(np.linalg.eigvals(rom.A - other @ rom.C).real), default_poles(10, -0.4, 0.4),
                       atol=1e-6)
    monkeypatch.setattr(observer, "REMEMBERED_GAINS", 1)
    luenberger_gain(rom, default_poles(10, -0.3, 0.3))  # the two remembered make room
    assert len(observer._GAINS) == 1 and len(calls) == 4
    luenberger_gain(rom)  # forgotten: placed again
    assert len(calls) == 5


def test_kalman_gain_equals_python_controls_dlqe():
    """The steady-state predictor gain equals python-control's dlqe (same Q, R, G = I) to 1e-8, and
    so do the estimator poles; the gain is not zero (the model is stable, so a zero gain would also
    give a stable error)."""
    import control

    rom = position_observed_model()
    for q, r in [(1e-3, 1e-2), (1.0, 1e-4)]:
        gain = kalman_gain(rom, q, r)
        ref, _, poles = control.dlqe(rom.A, np.eye(rom.r), rom.C, q * np.eye(rom.r), r * np.eye(rom.p))
        assert np.abs(gain - ref).max() < 1e-8 * np.abs(ref).max()  # two DARE solvers: round-off
        assert np.allclose(np.sort_complex(np.linalg.eigvals(rom.A - gain @ rom.C)), np.sort_complex(poles),
                           atol=1e-8)
        assert np.abs(gain).max() > 1e-2


def test_estimation_laws():
    rom = position_observed_model()
    rng = np.random.default_rng(2)
    u = rng.standard_normal((3, 300))
    x0 = rng.standard_normal(10)
    y = rom.simulate(u, x0=x0)
    assert relative_error(y, np.zeros_like(y)) == pytest.approx(1.0)
    assert np.array_equal(open_loop(rom, u), rom.simulate(u))
    gain = luenberger_gain(rom)
    y_hat, x_hat = closed_loop(rom, u, y, gain, return_states=True)
    _, x_true = rom.simulate(u, x0=x0, return_states=True)
    err = np.linalg.norm(x_hat - x_true, axis=0)
    assert err[0] > 0.1 and err[-1] < 1e-12 * err[0] + 1e-12
    assert relative_error(y[:, 100:], y_hat[:, 100:]) < 1e-10


def test_the_study_training_inputs_miss_the_common_mode_direction():
    """Closed form: 0/120/240-degree sinusoids of equal amplitude sum to zero, so trials 40, 17, 36 span
    2 of the 3 antagonistic directions, and a single-segment trial has 1/sqrt(3) of its norm outside."""
    from eelrom.config import TrialsConfig
    from eelrom.estimation import input_span, outside_fraction
    from eelrom.fem.trials import trial_inputs

    cfg = TrialsConfig().params()
    u = {t: trial_inputs(t, 50.0, cfg, 1000, 0.01) for t in (40, 17, 36, 1, 22, 33, 19, 39)}
    span = input_span(u[t] for t in (40, 17, 36))
    assert span.shape == (6, 2)
    assert np.allclose(span.T @ span, np.eye(2), atol=1e-12)
    common = np.array([1, -1, 1, -1, 1, -1]) / np.sqrt(6)
    assert np.allclose(span.T @ common, 0, atol=1e-10)
    for t in (1, 22, 33):  # one segment driven, low or high amplitude
        assert outside_fraction(u[t], span) == pytest.approx(1 / np.sqrt(3), rel=1e-6)
    for t in (19, 39):  # all three segments, other frequencies
        assert outside_fraction(u[t], span) < 1e-8
    assert input_span(u[t] for t in (40, 1)).shape == (6, 3)  # a single-segment trial completes the span
    assert outside_fraction(np.zeros((6, 5)), span) == 0.0 and input_span([np.zeros((6, 5))]).shape == (6, 0)


def test_a_rom_is_exact_inside_its_training_input_span_and_blind_outside():
    """DMDc on an exact linear system trained with inputs of rank 2 (of 3): test inputs in that span are
    predicted to round-off, a test input along the missing direction is not predicted at all."""
    from eelrom.estimation import input_span, outside_fraction
    from eelrom.rom import fit_dmdc

    rng = np.random.default_rng(4)
    n, kk = 8, 400
    a = np.linalg.qr(rng.standard_normal((n, n)))[0] * 0.95
    b = rng.standard_normal((n, 3))
    mix = np.array([[1.0, 0.0], [0.0, 1.0], [-1.0, -1.0]])  # u1 + u2 + u3 = 0, like the study's trials

    def run(u):
        x = np.zeros((n, u.shape[1]))
        for i in range(u.shape[1] - 1):
            x[:, i + 1] = a @ x[:, i] + b @ u[:, i]
        return x

    u_train = mix @ rng.standard_normal((2, kk))
    x_train = run(u_train)
    rom = fit_dmdc(x_train, u_train, x_train, r=n, dt=0.01)
    span = input_span([u_train])
    inside = mix @ rng.standard_normal((2, 300))
    missing = np.ones((3, 1)) @ rng.standard_normal((1, 300))
    assert outside_fraction(inside, span) < 1e-12 and outside_fraction(missing, span) == pytest.approx(1.0)
    assert relative_error(run(inside), open_loop(rom, inside)) < 1e-8
    assert relative_error(run(missing), open_loop(rom, missing)) == pytest.approx(1.0, abs=1e-6)  # predicts 0
