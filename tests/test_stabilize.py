"""Stabilizing an unstable fit: the projected spectrum and the least-squares refit of B and D."""

import numpy as np
import pytest

from eelrom.rom import LinearROM
from eelrom.rom.stabilize import project_spectrum, spectral_radius, stabilize


def system(seed, radius=0.97, feedthrough=False):
    """A stable system with a lightly damped pair at ``radius`` and real poles inside, plus data from rest."""
    rng = np.random.default_rng(seed)
    v = rng.standard_normal((6, 6))
    lam = np.array([radius * np.exp(0.3j), radius * np.exp(-0.3j), 0.8, 0.6, -0.4, 0.2])
    # a real A with those eigenvalues: the pair as a rotation block in the basis v
    block = np.diag(lam.real)
    block[0, 1], block[1, 0] = radius * np.sin(0.3), -radius * np.sin(0.3)
    a = v @ block @ np.linalg.inv(v)
    b, c = rng.standard_normal((6, 4)), rng.standard_normal((10, 6))
    d = rng.standard_normal((10, 4)) if feedthrough else np.zeros((10, 4))
    true = LinearROM(a, b, c, d, 0.01)
    u = [rng.standard_normal((4, 300)) for _ in range(2)]
    u[1][1] = -u[1][0]  # a trial with dependent inputs, as antagonistic pairs give
    return true, v, block, u, [true.simulate(ui) for ui in u]


def test_the_projection_moves_only_the_eigenvalues_outside_onto_the_circle():
    true, v, block, *_ = system(0)
    grown = block.copy()
    grown[:2, :2] *= 1.4 / 0.97  # the pair at |lambda| = 1.4, same angle
    a = v @ grown @ np.linalg.inv(v)
    p = project_spectrum(a, 0.97)
    assert np.allclose(np.sort_complex(np.linalg.eigvals(p)), np.sort_complex(np.linalg.eigvals(true.A)), atol=1e-10)
    assert np.isrealobj(p) and spectral_radius(p) == pytest.approx(0.97, abs=1e-12)
    assert project_spectrum(true.A, 0.99) is true.A


@pytest.mark.parametrize("feedthrough", [False, True])
def test_the_refit_recovers_b_and_d_when_the_projection_recovers_a(feedthrough):
    # the fit has the true eigenvectors and a pair grown outside the circle; projected onto the true
    # radius, A is the true one, and the output-error refit must give back the system's outputs
    true, v, block, u, y = system(1, feedthrough=feedthrough)
    grown = block.copy()
    grown[:2, :2] *= 1.2 / 0.97
    rng = np.random.default_rng(5)
    fit = LinearROM(v @ grown @ np.linalg.inv(v), true.B + 0.3 * rng.standard_normal(true.B.shape), true.C,
                    true.D + (0.3 if feedthrough else 0.0) * rng.standard_normal(true.D.shape), 0.01, method="dmdc")
    s = stabilize(fit, u, y, max_radius=0.97)
    assert spectral_radius(s.A) == pytest.approx(0.97, abs=1e-12)
    for ui, yi in zip(u, y):
        assert np.abs(s.simulate(ui) - yi).max() < 1e-8 * np.abs(yi).max()
    # trial 0 has independent inputs: B and D themselves are identified there
    assert np.allclose(s.B, true.B, atol=1e-8) and np.allclose(s.D, true.D, atol=1e-8)
    info = s.metadata["stabilized"]
    assert info["radius_before"] == pytest.approx(1.2) and info["training_error_refitted"] < 1e-8
    assert info["training_error_projected"] > 0.05 and s.method == "dmdc"


def test_a_stable_rom_is_returned_unchanged_and_bad_data_is_refused():
    true, _, _, u, y = system(2)
    assert stabilize(true, u, y) is true
    with pytest.raises(Exception, match="inputs"):
        stabilize(LinearROM(2 * true.A, true.B, true.C, true.D, 0.01), [u[0][:3]], [y[0]])
    with pytest.raises(Exception, match="max_radius"):
        stabilize(true, u, y, max_radius=1.5)
