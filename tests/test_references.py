"""References and tracking metrics."""

import numpy as np
import pytest

from eelrom.control.metrics import last_seconds, pointwise_rms_error, pointwise_tracking_error, tracking_error
from eelrom.control.references import (PROFILES, WAVENUMBERS, BodyPlan, bends_from_markers, bio_reference,
                                       centerline_from_bends, load_marker_csv, physical_bends, physical_reference)


def test_bio_reference_is_the_formula_at_equal_arc_length():
    L, dt = 1117.0, 0.01
    y = bio_reference(300, dt, amplitude=30.0, alpha=3.5, frequency=1.0, wavenumber=1.5, length=L)
    assert y.shape == (40, 300)
    t = np.arange(300) * dt
    s = np.linspace(0, L, 20)
    z_formula = 30.0 * np.exp(3.5 * (s[:, None] / L - 1)) * np.sin(2 * np.pi * 1.5 * s[:, None] / L - 2 * np.pi * 1.0 * t)
    assert np.allclose(y[1::2], z_formula, atol=1e-9)
    # consecutive points are one arc-length step apart along the curve (chord <= arc, nearly equal)
    pts = np.stack([y[0::2], y[1::2]], axis=-1)
    chords = np.linalg.norm(np.diff(pts, axis=0), axis=-1)
    assert np.allclose(chords, L / 19, rtol=2e-3)
    assert np.all(np.diff(y[0::2], axis=0) < 0)  # tailward is -x
    # the same gait in the other units: 1.5 waves = 3 pi rad per body length = 3 pi / L rad per mm
    for k, unit in [(3 * np.pi, "rad_per_body_length"), (3 * np.pi / L, "rad_per_mm")]:
        other = bio_reference(10, dt, wavenumber=k, wavenumber_unit=unit, length=L)
        assert np.allclose(other, bio_reference(10, dt, wavenumber=1.5, length=L), atol=1e-9)


def test_bio_reference_at_one_wave_per_body_length_has_one_wavelength_and_travels_tailward():
    """k = 1: at equal arc length the z profile (divided by its envelope) is one full sine period from
    head to tail, and its crest moves tailward at f L / k mm/s."""
    L, dt, f, alpha = 1117.0, 0.001, 0.5, 1.0
    n_pts = 201
    y = bio_reference(1001, dt, amplitude=30.0, alpha=alpha, frequency=f, wavenumber=1.0, length=L, n_points=n_pts)
    s = np.linspace(0, L, n_pts)
    carrier = y[1::2] / (30.0 * np.exp(alpha * (s[:, None] / L - 1)))
    # one wavelength: the carrier at the head equals that at the tail, with two sign changes between
    assert np.allclose(carrier[0], carrier[-1], atol=1e-9)
    col = carrier[:, 137]
    assert np.count_nonzero(np.diff(np.sign(col[np.abs(col) > 1e-9]))) == 2
    # the crest (the carrier's maximum, refined by a parabola) travels at f L / k
    def crest(c):
        i = int(np.argmax(c))
        i = min(max(i, 1), len(c) - 2)
        a, b, d = c[i - 1], c[i], c[i + 1]
        return s[i] + 0.5 * (a - d) / (a - 2 * b + d) * (s[1] - s[0])
    t0, t1 = 100, 900  # 0.8 s apart: the crest moves 0.4 L, staying inside the body
    speed = (crest(carrier[:, t1]) - crest(carrier[:, t0])) / ((t1 - t0) * dt)
    assert speed == pytest.approx(f * L / 1.0, rel=1e-3)


def test_bio_wavenumber_unit_spellings():
    from eelrom.config import BioGrid

    assert BioGrid(wavenumber_unit="per_body_length").wavenumber_unit == "waves_per_body_length"
    assert BioGrid(wavenumber_unit="per_mm").wavenumber_unit == "rad_per_mm"
    assert BioGrid().wavenumber_unit == "waves_per_body_length"
    with pytest.raises(ValueError, match="wavenumber_unit"):
        BioGrid(wavenumber_unit="degrees")


def test_physical_recipe_gives_twenty_references_with_the_documented_gait():
    body = BodyPlan()
    refs = {(k, p): physical_reference(1000, 0.01, wavenumber=k, profile=p) for k in WAVENUMBERS for p in PROFILES}
    assert len(refs) == 20
    assert np.allclose(1 / np.array(WAVENUMBERS), [0.67, 1.00, 1.33, 1.67, 2.00], atol=0.005)
    for (k, p), y in refs.items():
        assert y.shape == (40, 1000)
        assert np.allclose(y[1::2][:2], 0) and np.allclose(y[0:4:2, 0], [0.0, -1117.0 / 19])  # clamped head
        assert np.abs(y[1::2]).max() > 50.0  # the tail swings
    # amplitude profile: the lagged square waves settle at the profile's bends, deg
    t = np.arange(0, 6, 0.001)
    for p, amps in PROFILES.items():
        b = physical_bends(t, 1.0, p)
        assert np.allclose(np.abs(b[:, -2000:]).max(axis=1), amps, rtol=0.02)  # over the last period
    # wavelength: the phase lag between segments i and i+1 is 2 pi k (spacing / L)
    b = physical_bends(t, 0.75, "B", frequency=0.5, lag=1e-4)
    crossings = [t[np.flatnonzero(np.diff(np.sign(bi)) > 0)][1] for bi in b]
    mids = np.array([(s0 + s1) / 2 for s0, s1 in body.segments])
    assert np.allclose(np.diff(crossings), 0.75 * np.diff(mids) / body.length / 0.5, atol=2e-3)


def test_constant_curvature_arc_has_the_right_chord():
    body = BodyPlan(length=400.0, segments=((100.0, 300.0),))
    theta = 60.0
    x, z = centerline_from_bends(np.array([[theta]]), body, np.array([100.0, 300.0, 400.0]))
    chord = np.hypot(x[1] - x[0], z[1] - z[0])
    rad = 200.0 / np.radians(theta)
    assert chord[0] == pytest.approx(2 * rad * np.sin(np.radians(theta) / 2), rel=1e-5)
    # the tail continues straight at the final heading
    assert np.degrees(np.arctan2(z[2] - z[1], -(x[2] - x[1])))[0] == pytest.approx(theta, abs=0.01)


def test_marker_csv_goes_through_the_same_path(tmp_path):
    body = BodyPlan()
    bends = np.array([[20.0, -10.0], [5.0, 15.0], [-30.0, 25.0]])
    # markers at each segment's end (couple), in physical scale (1/3)
    pts_x, pts_z = [], []
    for i in range(3):
        x, z = centerline_from_bends(bends, body, np.array([body.segments[i][1]]))
        pts_x.append(x[0] / 3), pts_z.append(z[0] / 3)
    markers = np.stack([np.stack([pts_x[i], pts_z[i]], axis=-1) for i in range(3)], axis=1)  # (frames, 3, 2)
    assert np.allclose(bends_from_markers(markers, body), bends, atol=0.1)  # forward model is discretized at L/4000
    csv = tmp_path / "run.csv"
    rows = np.column_stack([[0.0, 1.0], markers.reshape(2, 6)])
    np.savetxt(csv, rows, delimiter=",", header="time,m1_x,m1_y,m2_x,m2_y,m3_x,m3_y", comments="")
    y = load_marker_csv(csv, 101, 0.01)
    assert y.shape == (40, 101) and np.isfinite(y).all()


def test_metrics():
    rng = np.random.default_rng(0)
    ref = rng.standard_normal((40, 200))
    assert tracking_error(ref, np.zeros_like(ref)) == pytest.approx(1.0)
    assert tracking_error(ref, ref) == 0.0
    assert np.allclose(pointwise_tracking_error(ref, np.zeros_like(ref)), 1.0)
    y = ref + 0.1
    assert np.allclose(pointwise_rms_error(ref, y), 0.1 * np.sqrt(200 / 199))
    w = last_seconds(200, 0.01, 0.5)
    assert (w.start, w.stop) == (150, 200)
    # the x rows never count
    y2 = ref.copy()
    y2[0::2] += 100.0
    assert tracking_error(ref, y2) == 0.0
    assert tracking_error(ref, np.zeros_like(ref), points=range(2, 20)) == pytest.approx(1.0)
    # a point the reference holds still (a clamped head) has no relative error, not ||e|| / 1e-300
    still = ref.copy()
    still[1::2][:3] = 0.0
    e = pointwise_tracking_error(still, y)
    assert np.isnan(e[:3]).all() and np.allclose(e[3:], pointwise_tracking_error(ref, y)[3:])


def test_bio_and_physical_references_are_displacements_from_the_straight_body_at_rest():
    """The control stage centers them on the body at rest, not on the mesh's neutral output (whose
    control points sit a few mm off the midline): zero amplitude or zero bends ask for no motion,
    and the z a bio gait asks of each point is the formula itself."""
    from conftest import ROOT
    from eelrom.config import load_plan
    from eelrom.control.references import neutral_output
    from eelrom.stages import control_reference

    geometry = load_plan(ROOT / "pipelines" / "tiny.yaml").mesh.geometry
    L, dt, n = geometry.length, 0.01, 200
    rest = neutral_output(L, 20)
    assert np.allclose(rest[0::2], -np.linspace(0, L, 20)) and not rest[1::2].any()
    spec = {"kind": "bio", "amplitude": 0.0, "alpha": 1.0, "frequency": 0.5, "wavenumber": 1.0,
            "wavenumber_unit": "waves_per_body_length", "zero": "rest"}
    assert np.abs(control_reference(spec, None, None, n, dt, geometry)).max() < 1e-9
    y = control_reference({**spec, "amplitude": 30.0}, None, None, n, dt, geometry)
    s, t = np.linspace(0, L, 20)[:, None], np.arange(n) * dt
    assert np.allclose(y[1::2], 30.0 * np.exp(s / L - 1) * np.sin(2 * np.pi * s / L - np.pi * t), atol=1e-9)
    assert np.abs(y[0::2]).max() < 0.05 * L  # x: only the curve's foreshortening
    phys = control_reference({"kind": "physical", "wavenumber": 1.0, "profile": "B", "frequency": 0.5, "lag": 0.15,
                              "zero": "rest"}, None, None, n, dt, geometry)
    assert not phys[:4].any()  # the clamped head points 0 and 1 do not move
    assert np.allclose(phys[:, 0], 0.0, atol=1e-9)  # at rest when the bends start from zero
