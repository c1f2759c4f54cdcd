"""The closed loop on a linear plant equal to the ROM."""

import numpy as np
import pytest

from eelrom.control import MPC, Controller, antagonistic_map
from eelrom.control.disturbance import OutputDisturbance, joint_error_radius, joint_kalman_gains
from eelrom.control.loop import LinearPlant, run_loop
from eelrom.errors import InvalidArgument
from eelrom.control.metrics import bound_share, tracking_error
from eelrom.estimation import luenberger_gain
from eelrom.rom import LinearROM


def plant_rom(seed=0):
    rng = np.random.default_rng(seed)
    a = np.linalg.qr(rng.standard_normal((6, 6)))[0] * 0.95
    return LinearROM(a, rng.standard_normal((6, 6)), rng.standard_normal((40, 6)), np.zeros((40, 6)), 0.01)


def test_closed_loop_tracks_a_feasible_reference_without_model_error():
    rom = plant_rom()
    steps, horizon = 300, 20
    t = np.arange(steps + horizon + 1) * 0.01
    w = 0.5 * np.stack([np.sin(2 * np.pi * 1.0 * t + ph) for ph in (0.0, 2.1, 4.2)])
    reference = rom.simulate(antagonistic_map(6) @ w)  # realized by the plant: feasible
    mpc = MPC(rom, horizon=horizon, output_weights=np.tile([0.0, 1.0], 20), input_weight=1e-6, rate_weight=1e-6,
              u_max=1.0)
    log = run_loop(LinearPlant(rom), Controller(mpc, luenberger_gain(rom), reference), steps)
    e_r = tracking_error(reference[:, : steps + 1], log.outputs)
    assert e_r < 0.05, e_r
    assert log.status.all() and np.abs(log.inputs).max() <= 1.0
    assert np.array_equal(log.inputs[1::2], -log.inputs[0::2])


def test_do_nothing_scores_one():
    rom = plant_rom(1)
    steps, horizon = 100, 10
    ref = rom.simulate(antagonistic_map(6) @ np.random.default_rng(0).uniform(-1, 1, (3, steps + horizon + 1)))
    mpc = MPC(rom, horizon=horizon, output_weights=np.zeros(40), input_weight=1.0, rate_weight=1.0, u_max=1.0)
    log = run_loop(LinearPlant(rom), Controller(mpc, luenberger_gain(rom), ref), steps)
    assert np.abs(log.inputs).max() == 0.0
    assert tracking_error(ref[:, : steps + 1], log.outputs) == 1.0


def test_bound_share_counts_the_inputs_at_either_bound():
    u = np.array([[80.0, -80.0, 79.9, 0.0], [80.0, 80.0, -80.0, -80.0 * (1 - 1e-12)]])
    assert bound_share(u, 80.0) == 6 / 8
    assert bound_share(np.zeros((3, 5)), 80.0) == 0.0


def test_a_diverging_plant_ends_the_run_as_a_result():
    from eelrom.errors import SimulationDiverged

    rom = plant_rom(2)

    class Breaks(LinearPlant):
        def step(self, u):
            if self.n == 5:
                raise SimulationDiverged("step 5: an element inverted")
            self.n += 1
            super().step(u)

    plant = Breaks(rom)
    plant.n = 0
    mpc = MPC(rom, horizon=5, output_weights=np.ones(40), input_weight=1.0, rate_weight=1.0, u_max=1.0)
    ref = np.ones((40, 20))
    log = run_loop(plant, Controller(mpc, luenberger_gain(rom), ref), 10)
    assert log.diverged_at == 5 and "inverted" in log.divergence
    assert np.isfinite(log.outputs[:, :6]).all() and np.isnan(log.outputs[:, 6:]).all()
    assert np.isnan(tracking_error(ref[:, :11], log.outputs))


@pytest.mark.parametrize("design", ["own", "kalman", "kalman-current"])
def test_disturbance_estimate_removes_the_offset_of_a_wrong_steady_state_gain(design):
    # the plant's input gain is 30% above the ROM's; the reference is the plant's own response to a
    # constant input (feasible for the plant). The study's loop keeps a steady error; the offset-free
    # loop (output-disturbance estimate) drives it towards zero, with the disturbance's own gain beside
    # the Luenberger observer or with both designed as one Kalman predictor
    rom = plant_rom(3)
    plant_model = LinearROM(rom.A, 1.3 * rom.B, rom.C, rom.D, rom.dt)
    steps, horizon = 400, 20
    w = np.tile(np.array([[0.4], [-0.3], [0.2]]), (1, steps + horizon + 1))
    reference = plant_model.simulate(antagonistic_map(6) @ w)
    late = slice(300, steps + 1)
    errors = {}
    for on in (False, True):
        mpc = MPC(rom, horizon=horizon, output_weights=np.ones(40), input_weight=1e-3, rate_weight=1e-3, u_max=5.0)
        gain, dist = luenberger_gain(rom), OutputDisturbance(40, 0.2 if on and design == "own" else 0.0)
        timing, m = "predictor", None
        if on and design.startswith("kalman"):
            gain, _, m = joint_kalman_gains(rom, dist, 0.1, 0.1, 1.0)
            timing = "current" if design == "kalman-current" else timing
        assert not on or joint_error_radius(rom, gain, dist) < 1
        log = run_loop(LinearPlant(plant_model), Controller(mpc, gain, reference, disturbance=dist,
                                                            observer_timing=timing, filter_gain=m), steps)
        errors[on] = tracking_error(reference[:, late], log.outputs[:, late])
    assert errors[True] < 0.1 * errors[False] and errors[True] < 0.01, errors


def test_the_kalman_filter_gain_is_the_riccati_recursions_limit_and_the_loop_applies_it():
    """M of joint_kalman_gains equals the gain of the time-varying Kalman filter iterated to
    convergence (the covariance recursion, independent of scipy's DARE); with current timing the
    loop's estimates are the prediction corrected by M times y_k's residual, recomputed by hand."""
    rom = plant_rom(4)
    dist = OutputDisturbance(40, frequency=2.0, dt=0.01, decay=0.99)
    l, k, m = joint_kalman_gains(rom, dist, 0.1, 0.05, 1.0)
    r, nz = rom.r, dist.F.shape[0]
    a = np.block([[rom.A, np.zeros((r, nz))], [np.zeros((nz, r)), dist.F]])
    c = np.hstack([rom.C, dist.E])
    q = np.zeros((r + nz, r + nz))
    q[:r, :r], q[r:, r:] = 0.01 * rom.B @ rom.B.T, 0.05 ** 2 * np.eye(nz)
    p = np.eye(r + nz)
    for _ in range(3000):  # prior covariance: update by y, then predict
        gain = p @ c.T @ np.linalg.inv(c @ p @ c.T + np.eye(40))
        p = a @ (p - gain @ c @ p) @ a.T + q
    assert np.allclose(m, gain, atol=1e-6) and np.allclose(np.vstack([l, k]), a @ m)

    steps, horizon = 40, 10
    t = np.arange(steps + horizon + 1) * 0.01
    ref = rom.simulate(antagonistic_map(6) @ (0.3 * np.stack([np.sin(4 * np.pi * t + ph) for ph in (0, 1, 2)])))
    mpc = MPC(rom, horizon=horizon, output_weights=np.ones(40), input_weight=1e-3, rate_weight=1e-3, u_max=0.5)
    log = run_loop(LinearPlant(LinearROM(rom.A, 1.2 * rom.B, rom.C, rom.D, rom.dt), x0=0.1 * np.ones(6)),
                   Controller(mpc, l, ref, disturbance=dist, observer_timing="current", filter_gain=m), steps)
    xi, u_prev = np.zeros(r + nz), np.zeros(6)
    for step in range(steps):
        xi = a @ xi + np.concatenate([rom.B @ u_prev, np.zeros(nz)]) if step else xi
        xi = xi + m @ (log.outputs[:, step] - c @ xi - rom.D @ u_prev)
        assert np.allclose(log.estimates[:, step], xi[:r], atol=1e-10)
        u_prev = log.inputs[:, step]
    with pytest.raises(InvalidArgument, match="filter gain"):
        Controller(mpc, l, ref, disturbance=dist, observer_timing="current")


def test_an_estimator_pair_that_is_unstable_together_is_refused():
    rom = plant_rom(3)
    mpc = MPC(rom, horizon=5, output_weights=np.ones(40), input_weight=1.0, rate_weight=1.0, u_max=1.0)
    gain = luenberger_gain(rom, np.full(6, -0.9))
    dist = OutputDisturbance(40, 0.95)
    assert joint_error_radius(rom, gain, dist) > 1
    with pytest.raises(InvalidArgument, match="unstable together"):
        Controller(mpc, gain, np.zeros((40, 10)), disturbance=dist)


def test_study_code_loop_timing_follows_its_recursions():
    """observer_timing 'current' and previous_input 'zero' (the study's loop): the recorded estimates obey
    x_k = (A - L C) x_{k-1} + (B - L D) u_{k-1} + L y_k from x_{-1} = 0, and every applied input is the
    first input the MPC plans from that estimate with u_{-1} = 0, recomputed solve by solve."""
    rom = plant_rom(2)
    steps, horizon = 30, 12
    t = np.arange(steps + horizon + 1) * 0.01
    ref = rom.simulate(antagonistic_map(6) @ (0.3 * np.stack([np.sin(2 * np.pi * t + ph) for ph in (0, 1, 2)])))
    gain = luenberger_gain(rom)

    def controller():
        return MPC(rom, horizon=horizon, output_weights=np.tile([0.0, 1.0], 20), input_weight=1e-3,
                   rate_weight=1.0, u_max=0.5)

    log = run_loop(LinearPlant(rom, x0=0.1 * np.ones(6)),
                          Controller(controller(), gain, ref, previous_input="zero", observer_timing="current"), steps)
    a_lc, b_ld = rom.A - gain @ rom.C, rom.B - gain @ rom.D
    x = np.zeros(6)
    check = controller()
    for k in range(steps):
        x = (a_lc @ x + b_ld @ log.inputs[:, k - 1] if k else 0.0) + gain @ log.outputs[:, k]
        assert np.allclose(log.estimates[:, k], x, atol=1e-12)
        u0 = check.solve(x, ref[:, k + 1:k + 1 + horizon], np.zeros(6))[:, 0]
        assert np.allclose(log.inputs[:, k], u0, atol=1e-8)
    # the rate penalty against zero is not the one against the applied input: the two loops differ
    applied = run_loop(LinearPlant(rom, x0=0.1 * np.ones(6)),
                              Controller(controller(), gain, ref, observer_timing="current"), steps)
    assert np.abs(applied.inputs - log.inputs).max() > 1e-3


def test_the_harm_guard_backs_off_a_controller_whose_model_is_wrong_and_leaves_a_good_one_alone():
    # the plant's inputs act with the opposite sign of the ROM's: tracking drives the outputs away
    from eelrom.control.guard import HarmGuard

    rom = plant_rom(4)
    wrong = LinearROM(rom.A, -rom.B, rom.C, rom.D, rom.dt)
    steps, horizon = 300, 20
    t = np.arange(steps + horizon + 1) * 0.01
    ref = rom.simulate(antagonistic_map(6) @ (0.3 * np.stack([np.sin(2 * np.pi * t + ph) for ph in (0, 1, 2)])))

    def mpc_of(factor):
        return MPC(rom, horizon=horizon, output_weights=np.ones(40), input_weight=1e-3 * factor,
                   rate_weight=1e-3 * factor, u_max=1.0)

    def run(plant_rom, guarded):
        guard = HarmGuard(np.ones(40), window=20) if guarded else None
        ctl = Controller(mpc_of(1.0), luenberger_gain(rom), ref, guard=guard, backed_off=mpc_of)
        log = run_loop(LinearPlant(plant_rom), ctl, steps)
        return tracking_error(ref[:, : steps + 1], log.outputs), ctl, log

    harm, _, _ = run(wrong, False)
    guarded, ctl, log = run(wrong, True)
    # larger weights cannot mend a sign error: the harm grows severe and the guard stops the controller
    assert harm > 1.0 and guarded < 0.5 * harm and ctl.guard.stopped and ctl.guard.events >= 1, (harm, guarded)
    late = slice(steps - 30, steps + 1)
    assert not log.inputs[:, -30:].any()  # zero pressure once stopped
    assert tracking_error(ref[:, late], log.outputs[:, late]) < 1.05  # the robot relaxes: no worse than nothing
    good, ctl, _ = run(rom, True)
    assert good < 0.05 and ctl.guard.events == 0
    with pytest.raises(InvalidArgument, match="backed_off"):
        Controller(mpc_of(1.0), luenberger_gain(rom), ref, guard=HarmGuard(np.ones(40), window=30))


def test_a_guarded_controller_that_starts_careful_earns_its_nominal_weights_on_a_good_model():
    from eelrom.control.guard import HarmGuard

    rom = plant_rom(4)
    steps, horizon = 300, 20
    t = np.arange(steps + horizon + 1) * 0.01
    ref = rom.simulate(antagonistic_map(6) @ (0.3 * np.stack([np.sin(2 * np.pi * t + ph) for ph in (0, 1, 2)])))
    built = []

    def mpc_of(factor):
        built.append(factor)
        return MPC(rom, horizon=horizon, output_weights=np.ones(40), input_weight=1e-3 * factor,
                   rate_weight=1e-3 * factor, u_max=1.0)

    free = run_loop(LinearPlant(rom), Controller(mpc_of(1.0), luenberger_gain(rom), ref), steps)
    guard = HarmGuard(np.ones(40), window=20, start_factor=100.0)
    ctl = Controller(mpc_of(100.0), luenberger_gain(rom), ref, guard=guard, backed_off=mpc_of)
    log = run_loop(LinearPlant(rom), ctl, steps)
    assert guard.factor == 1.0 and guard.events == 0 and built[-2:] == [10.0, 1.0]
    e_free, e_careful = (tracking_error(ref[:, : steps + 1], lg.outputs) for lg in (free, log))
    assert e_careful < 0.1 and e_careful < e_free + 0.05, (e_free, e_careful)
    late = slice(100, steps)  # from the fourth window on, the loop is the unguarded one's
    assert np.abs(log.inputs[:, late] - free.inputs[:, late]).max() < 0.05


def test_the_guard_trusts_from_the_start_only_a_rom_that_follows_its_training_trials():
    from eelrom.stages.control_runs import guard_start_factor, training_fit

    rom = plant_rom(5)
    rng = np.random.default_rng(1)
    trials = []
    for _ in range(2):
        u = rng.standard_normal((6, 200))
        trials.append({"inputs": u, "outputs": rom.simulate(u)})
    from eelrom.config import ControlConfig

    cfg = ControlConfig(guard_start_factor="auto", guard_trusted_fit=0.05)
    exact = training_fit(rom, trials)
    assert exact < 1e-10 and guard_start_factor(cfg, exact) == 1.0
    # the same dynamics with a tenth of the input gain on one channel: the observer cannot follow
    b = rom.B.copy()
    b[:, 0] *= 0.1
    wrong = training_fit(LinearROM(rom.A, b, rom.C, rom.D, rom.dt), trials)
    assert wrong > 0.05 and guard_start_factor(cfg, wrong) == 100.0
    assert guard_start_factor(cfg.model_copy(update={"guard_start_factor": 1.0}), wrong) == 1.0
