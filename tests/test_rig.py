"""The robot as built: each perturbation changes the plant as stated, and never the controller."""

import math

import numpy as np
import pytest

from eelrom.config import ConfigError, PlantConfig
from eelrom.control.loop import LinearPlant
from eelrom.control.rig import Rig, RigModel
from eelrom.rom import LinearROM


def echo(m=2):
    """A plant whose output after a step is the input of that step: y_{k+1} = u_k (p = m)."""
    return LinearPlant(LinearROM(np.zeros((m, m)), np.eye(m), np.eye(m), np.zeros((m, m)), 0.01))


def drive(rig, u, steps):
    """The rig's (true output, measurement) after each of ``steps`` steps of the constant command ``u``."""
    out = []
    for _ in range(steps):
        rig.step(np.asarray(u, float))
        out.append((rig.output().copy(), rig.measure().copy()))
    return out


def test_the_ideal_rig_passes_inputs_and_outputs_unchanged():
    rig = Rig(echo(), RigModel(), 0.01, 2)
    rng = np.random.default_rng(0)
    for _ in range(5):
        u = rng.standard_normal(2)
        rig.step(u)
        assert np.array_equal(rig.output(), u) and np.array_equal(rig.measure(), u)
    assert RigModel().ideal and not RigModel(input_delay=1).ideal and RigModel(noise_seed=4).ideal


def test_the_regulator_lag_has_the_first_order_step_response():
    tau, dt = 0.05, 0.01
    rig = Rig(echo(1), RigModel(regulator_lag=tau), dt, 1)
    y = np.array([o[0][0] for o in drive(rig, [1.0], 40)])
    # step k -> k+1 is driven by the pressure at t = (k + 1) dt: 1 - exp(-t / tau), exactly
    t = dt * np.arange(1, 41)
    assert np.allclose(y, 1 - np.exp(-t / tau), rtol=0, atol=1e-14)
    assert y[4] == pytest.approx(1 - math.exp(-1), abs=1e-14)  # one time constant: 63.2%


def test_the_input_gain_scales_each_input():
    rig = Rig(echo(), RigModel(input_gain=(0.8, 1.1)), 0.01, 2)
    rig.step(np.array([10.0, -10.0]))
    assert np.allclose(rig.output(), [8.0, -11.0]) and np.allclose(rig.pressure, [8.0, -11.0])
    with pytest.raises(Exception, match="3 factors"):
        Rig(echo(), RigModel(input_gain=(1.0, 1.0, 1.0)), 0.01, 2)


def test_delays_shift_inputs_and_measurements_by_whole_steps():
    rng = np.random.default_rng(1)
    u = rng.standard_normal((1, 30))
    rig = Rig(echo(1), RigModel(input_delay=2, measurement_delay=3), 0.01, 1)
    true, seen = [], []
    for k in range(30):
        rig.step(u[:, k])
        true.append(rig.output()[0])
        seen.append(rig.measure()[0])
    true, seen = np.array(true), np.array(seen)
    # output after step k is u_{k-2}; the controller sees it 3 steps later
    assert np.array_equal(true[:2], [0.0, 0.0]) and np.array_equal(true[2:], u[0, :28])
    assert np.array_equal(seen[3:], true[:-3]) and np.array_equal(seen[:3], [0.0, 0.0, 0.0])


def test_a_slow_measurement_is_held_and_noise_is_seeded_per_sample():
    rig = Rig(echo(1), RigModel(measurement_period=4), 0.01, 1)
    seen = []
    for k in range(12):
        rig.step(np.array([float(k + 1)]))
        seen.append(rig.measure()[0])
    assert seen == [0, 0, 0, 4, 4, 4, 4, 8, 8, 8, 8, 12]
    noisy = [Rig(echo(40), RigModel(noise_std=0.5, noise_seed=s), 0.01, 40) for s in (3, 3, 4)]
    samples = [np.array([m for _, m in drive(r, np.zeros(40), 200)]) for r in noisy]
    assert np.array_equal(samples[0], samples[1]) and not np.array_equal(samples[0], samples[2])
    assert samples[0].std() == pytest.approx(0.5, rel=0.02)  # 8,000 draws: 2% is over 2.5 sigma
    assert np.array_equal([o for o, _ in drive(noisy[0], np.zeros(40), 3)], np.zeros((3, 40)))  # truth unnoisy


def test_plant_config_names_only_what_differs_and_refuses_unknown_regions():
    assert PlantConfig().perturbation() == {} and PlantConfig(name="x", noise_seed=3).perturbation() == {}
    p = PlantConfig(name="soft", moduli_scale={"silicone": 0.8}, noise_std=0.5, noise_seed=2)
    assert p.perturbation() == {"moduli_scale": {"silicone": 0.8}, "noise_std": 0.5, "noise_seed": 2}
    assert p.region_scale(("silicone", "layer", "couple")) == (0.8, 1.0, 1.0)
    assert PlantConfig(moduli_scale=1.25).region_scale(("a", "b")) == (1.25, 1.25)
    with pytest.raises(ConfigError, match="wall"):
        PlantConfig(moduli_scale={"wall": 0.8}).region_scale(("silicone", "layer"))
    with pytest.raises(Exception, match="positive"):
        PlantConfig(input_gain=[1.0, 0.0])
    assert PlantConfig(regulator_lag=0.05, input_gain=[0.9, 1.0]).rig() == RigModel(regulator_lag=0.05,
                                                                                    input_gain=(0.9, 1.0))


def test_moduli_scale_scales_the_static_bend_and_mass_scale_the_mass(tiny_mesh_store):
    from eelrom.config import load_plan
    from eelrom.fem.params import Material
    from eelrom.fem.trials import build_model, build_simulator
    from eelrom.stages import stage_jobs
    from eelrom.stages.mesh_simulate import load_mesh
    from eelrom.store import ArtifactStore

    from conftest import ROOT

    plan = load_plan(ROOT / "pipelines" / "tiny.yaml")
    mesh = load_mesh(ArtifactStore(tiny_mesh_store).open(stage_jobs(plan, "mesh")["mesh"][0].ref))
    u = np.zeros(mesh.n_inputs)
    u[0], u[1] = 0.5, -0.5  # a small pressure: the bend is linear in the compliance
    tip = []
    for scale in (1.0, 0.8, 1.25):
        sim = build_simulator(mesh, Material(), moduli_scale=(scale,) * len(mesh.region_names))
        x = sim.static_solve(u, tol=1e-12).reshape(-1, 3) - mesh.nodes
        tip.append(np.abs(x).max())
    assert tip[1] / tip[0] == pytest.approx(1 / 0.8, rel=2e-3) and tip[2] / tip[0] == pytest.approx(1 / 1.25, rel=2e-3)
    nominal, heavy = build_model(mesh, Material()), build_model(mesh, Material(), mass_scale=1.5)
    assert heavy.mass.sum() == pytest.approx(1.5 * nominal.mass.sum(), rel=1e-14)
    assert nominal.mass.sum() == pytest.approx(Material().total_mass, rel=1e-12)
