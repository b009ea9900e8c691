"""Scan feature extractors (submap_slam.features) on hand cases and simulated scans with truth."""

from __future__ import annotations

import math

import numpy as np
import pytest
from pydantic import ValidationError

from submap_slam.datasets.laser_sim import (
    POLE,
    REFLECTOR,
    LaserConfig,
    LaserWorld,
    room_world,
    score_lines,
    score_points,
    simulate_scan,
    true_points,
)
from submap_slam.features import (
    LINE_EXTRACTORS,
    LineConfig,
    PoleConfig,
    ReflectorConfig,
    extract_poles,
    extract_reflectors,
    fit_circle,
    fit_line_tls,
    point_covariances,
    tls_line,
)

LASER = LaserConfig(sigma_range=0.01, dropout=0.02)
LINES = LineConfig(sigma_range=0.01)


@pytest.fixture(scope="module")
def scans():
    """Eight random rooms, one scan each from near the centre (fixed seeds)."""
    out = []
    for seed in range(8):
        rng = np.random.default_rng(seed)
        world = room_world(rng)
        pose = np.array([*rng.uniform(-1, 1, 2), rng.uniform(-math.pi, math.pi)])
        out.append((world, simulate_scan(world, pose, LASER, rng)))
    return out


def test_tls_line_by_hand():
    # points on x = 2 (the line ρ = 2, α = 0), spread ±1 m in y
    pts = np.array([[2.0, -1.0], [2.0, 0.0], [2.0, 1.0]])
    sigma = 0.1
    fit = fit_line_tls(pts, np.tile(np.eye(2) * sigma**2, (3, 1, 1)))
    assert fit.rho == pytest.approx(2.0) and fit.alpha == pytest.approx(0.0, abs=1e-12)
    # isotropic noise: var α = σ²/Σ s_i² = 0.01/2; var ρ = σ²/n (centroid on the normal); no correlation
    np.testing.assert_allclose(fit.cov, np.diag([sigma**2 / 3, sigma**2 / 2]), atol=1e-12)
    np.testing.assert_allclose(fit.endpoints, [[2, -1], [2, 1]], atol=1e-12)
    # the line y = -3 has its normal pointing down: ρ = 3, α = -π/2
    flipped = fit_line_tls(np.array([[-1.0, -3.0], [0.0, -3.0], [4.0, -3.0]]), np.tile(np.eye(2), (3, 1, 1)))
    assert flipped.rho == pytest.approx(3.0) and flipped.alpha == pytest.approx(-math.pi / 2)
    assert tls_line(pts) == pytest.approx((2.0, 0.0))


def test_tls_covariance_matches_monte_carlo():
    rng = np.random.default_rng(7)
    angles = np.radians(np.linspace(20, 70, 40))
    rho_true, alpha_true = 4.0, math.radians(40)
    ranges = rho_true / np.cos(angles - alpha_true)
    sr, sa = 0.03, math.radians(0.2)
    covs = point_covariances(ranges, angles, sr, sa)
    predicted = fit_line_tls(np.column_stack([ranges * np.cos(angles), ranges * np.sin(angles)]), covs).cov
    samples = []
    for _ in range(3000):
        r = ranges + sr * rng.standard_normal(len(ranges))
        a = angles + sa * rng.standard_normal(len(angles))
        fit = fit_line_tls(np.column_stack([r * np.cos(a), r * np.sin(a)]), covs)
        samples.append([fit.rho, fit.alpha])
    empirical = np.cov(np.array(samples).T)
    # 3000 samples: a variance is known to about ±2.6 % (1σ); allow 10 %
    np.testing.assert_allclose(np.diag(empirical), np.diag(predicted), rtol=0.10)
    corr = lambda c: c[0, 1] / math.sqrt(c[0, 0] * c[1, 1])
    assert abs(corr(empirical) - corr(predicted)) < 0.05
    assert abs(corr(predicted)) > 0.3  # the case has a real correlation to get right


def test_circle_fit_by_hand():
    theta = np.radians([200, 220, 240, 260, 280])
    pts = np.column_stack([3 + 0.5 * np.cos(theta), 1 + 0.5 * np.sin(theta)])
    centre, radius, rms = fit_circle(pts)
    np.testing.assert_allclose(centre, [3, 1], atol=1e-9)
    assert radius == pytest.approx(0.5, abs=1e-9) and rms < 1e-9
    with pytest.raises(ValueError, match="collinear"):
        fit_circle(np.array([[0.0, 0.0], [1.0, 1.0], [2.0, 2.0]]))
    with pytest.raises(ValueError, match="n >= 3"):
        fit_circle(np.zeros((2, 2)))


def test_reflectors_by_hand():
    angles = np.radians(np.arange(-10, 10.5, 0.5))
    ranges = np.full(len(angles), 20.0)
    intensity = np.zeros(len(angles))
    ranges[10:13], intensity[10:13] = 5.0, 8192  # a reflector at -5°..-4°
    intensity[30], intensity[32] = 8192, 16384  # a second, with one dark beam inside (max_gap = 2 bridges it)
    ranges[30:33] = 7.0
    found = extract_reflectors(ranges, angles, intensity, ReflectorConfig(radius=0.05))
    np.testing.assert_allclose(found.range, [5.05, 7.05])
    np.testing.assert_allclose(found.bearing, np.radians([-4.5, 5.5]))
    np.testing.assert_array_equal(found.beams, [[10, 12], [30, 32]])
    assert len(extract_reflectors(ranges, angles, intensity, ReflectorConfig(max_gap=0))) == 3
    assert len(extract_reflectors(ranges, angles, intensity, ReflectorConfig(max_range=6.0))) == 1


def test_reflectors_on_simulated_scans(scans):
    """Every reflector seen by at least one beam is found, none made up, within 6 cm
    (the mean range is the reflector's face: its 5 cm radius is the bulk of the error)."""
    true = found = matched = 0
    errors = []
    for world, scan in scans:
        centres, diameters = true_points(scan, world, (REFLECTOR,), 1)
        score = score_points(extract_reflectors(scan.ranges, scan.angles, scan.intensity), centres, diameters)
        true, found, matched = true + score.true, found + score.extracted, matched + score.matched
        errors += score.position_error.tolist()
    assert true >= 15
    assert matched / true >= 0.95 and matched / found >= 0.95
    assert max(errors) < 0.06


def test_poles_on_simulated_scans(scans):
    """Poles (and the reflectors' posts) seen by at least 2 beams (the extractor's min_points):
    recall ≥ 0.8, precision ≥ 0.8 (short pieces of wall make the false ones), median centre error
    below 5 cm (30 scans measured 0.89, 0.87, 1.5 cm: benchmarks/results/features.md)."""
    true = found = matched = 0
    errors = []
    for world, scan in scans:
        centres, diameters = true_points(scan, world, (POLE, REFLECTOR), 2)
        score = score_points(extract_poles(scan.ranges, scan.angles), centres, diameters)
        true, found, matched = true + score.true, found + score.extracted, matched + score.matched
        errors += score.position_error.tolist()
    assert true >= 20
    assert matched / true >= 0.8 and matched / found >= 0.8
    assert np.median(errors) < 0.05


def test_pole_centre_is_behind_its_face():
    world = LaserWorld(np.zeros((0, 2, 2)), np.array([[6.0, 0.0, 0.25]]), np.zeros((0, 3)))
    scan = simulate_scan(world, np.zeros(3), LaserConfig(sigma_range=0.0), np.random.default_rng(0))
    pole = extract_poles(scan.ranges, scan.angles)
    assert len(pole) == 1
    assert pole.range[0] == pytest.approx(6.0, abs=0.01)  # the face is at 5.75 m
    assert pole.diameter[0] == pytest.approx(0.5, abs=0.02)


@pytest.mark.parametrize("name", sorted(LINE_EXTRACTORS))
def test_line_extractors_on_simulated_scans(scans, name):
    """Walls seen by at least ``min_points`` beams: recall ≥ 0.85 and precision ≥ 0.9 for every
    extractor; the correct lines' direction errors have an RMS below 0.5°."""
    walls = found = extracted = correct = 0
    d_alpha = []
    for world, scan in scans:
        score = score_lines(LINE_EXTRACTORS[name](scan.ranges, scan.angles, LINES), scan, world, LINES.min_points)
        walls, found, extracted, correct = walls + score.walls, found + score.found, extracted + score.extracted, correct + score.correct
        d_alpha += score.d_alpha.tolist()
    assert walls >= 40
    assert found / walls >= 0.85 and correct / extracted >= 0.9
    assert math.degrees(np.sqrt(np.mean(np.square(d_alpha)))) < 0.5


def test_split_and_merge_line_covariances_are_consistent(scans):
    """The (ρ, α) errors of split-and-merge's correct lines under their covariances (the laser's
    σ = 1 cm, no angle noise): χ²₂, mean 2 (over 100 scans: 2.25, 5.6 % above the 95 % quantile; benchmarks/results/features.md)."""
    config = LINES.model_copy(update={"sigma_angle": 0.0})
    nees = np.concatenate([score_lines(LINE_EXTRACTORS["split_and_merge"](s.ranges, s.angles, config), s, w,
                                       config.min_points).nees for w, s in scans])
    assert len(nees) >= 80
    assert 1.4 < nees.mean() < 2.8  # the mean of 80 χ²₂ values has a standard deviation of 0.22
    assert np.mean(nees > 5.991) < 0.12


@pytest.mark.parametrize("name", sorted(LINE_EXTRACTORS))
def test_line_extractors_find_one_corner(name):
    """Two walls meeting at a corner (x = 4 and y = 3): exactly those two lines."""
    walls = np.array([[[4.0, -6.0], [4.0, 3.0]], [[4.0, 3.0], [-6.0, 3.0]]])
    world = LaserWorld(walls, np.zeros((0, 3)), np.zeros((0, 3)))
    scan = simulate_scan(world, np.zeros(3), LaserConfig(sigma_range=0.005), np.random.default_rng(1))
    lines = LINE_EXTRACTORS[name](scan.ranges, scan.angles, LINES)
    assert len(lines) == 2
    order = np.argsort(lines.alpha)
    np.testing.assert_allclose(lines.rho[order], [4.0, 3.0], atol=0.02)
    np.testing.assert_allclose(lines.alpha[order], [0.0, math.pi / 2], atol=math.radians(0.5))
    assert np.all(np.linalg.eigvalsh(lines.cov) > 0)


@pytest.mark.parametrize("name", sorted(LINE_EXTRACTORS))
def test_degenerate_scans_give_no_lines(name):
    a = np.linspace(-1, 1, 20)
    assert len(LINE_EXTRACTORS[name](np.zeros(20), a, LINES)) == 0  # every point at the sensor
    assert len(LINE_EXTRACTORS[name](np.full(20, 40.0), a, LINES)) == 0  # no return


def test_bad_scans_are_refused():
    a = np.linspace(-1, 1, 5)
    with pytest.raises(ValueError, match="ranges and angles"):
        extract_poles(np.ones(4), a)
    with pytest.raises(ValueError, match="beam 2"):
        LINE_EXTRACTORS["hough"](np.array([1, 1, np.nan, 1, 1.0]), a)
    with pytest.raises(ValueError, match="increasing"):
        extract_poles(np.ones(5), a[::-1])
    with pytest.raises(ValueError, match="intensity"):
        extract_reflectors(np.ones(5), a, None)
    with pytest.raises(ValidationError, match="threshold"):
        LineConfig(threshold=-1)
    with pytest.raises(ValidationError, match="bogus"):
        PoleConfig(bogus=1)
