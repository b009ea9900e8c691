"""The variance factors of estimators/submap/calibration.py: the truncated maximum-likelihood fit
against samples of known scale; the consecutive submaps' factor on a simulated world whose stated
sensor noise is right or too small; the relative-pose priors' factor on one whose stated odometry
noise is right or too small."""

import dataclasses

import numpy as np
import pytest
from scipy.stats import chi2

from submap_slam.datasets import ToolboxWorldConfig, simulate
from submap_slam.estimators.submap import estimator as submap_estimator
from submap_slam.estimators.submap.calibration import DisagreementScale, fit_truncated_scale
from submap_slam.runner import run

GATE = chi2.ppf(0.999, 2)


@pytest.mark.parametrize("dof", [2, 3])
@pytest.mark.parametrize("scale", [0.25, 1.0, 10.0])
def test_the_truncated_fit_recovers_the_scale_of_gated_samples(scale, dof):
    """Samples of s·χ²_dof kept only below the stated 0.999 gate: at s = 10 more than half of
    them are cut, and their plain mean / dof says under 4; the truncated fit says 10 within its
    standard error (2 dof: consecutive pairings; 3 dof: loop closures against their prior)."""
    rng = np.random.default_rng(int(scale * 100) + dof)
    gate = chi2.ppf(0.999, dof)
    d2 = scale * rng.chisquare(dof, 4000)
    kept = d2[d2 <= gate]
    estimate = fit_truncated_scale(kept, np.full(len(kept), gate), dof)
    tolerance = 4.0 / np.sqrt(len(kept)) + (0.1 if scale > 1 else 0.0)  # the cut samples carry less
    assert abs(estimate / scale - 1.0) < tolerance
    if scale == 10.0:
        assert np.mean(kept) / dof < 0.4 * scale  # what an untruncated estimate would say


@pytest.mark.parametrize("dof", [2, 3])
def test_the_fit_maximises_the_per_sample_truncated_likelihood_under_varied_gates(dof):
    """The fit works from sufficient statistics and the distinct gates; its answer is the
    maximum of the likelihood written sample by sample (scipy.stats), found on a fine grid."""
    rng = np.random.default_rng(40 + dof)
    gates = rng.choice(chi2.ppf(0.999, dof) * np.array([0.5, 1.0, 1.7, 3.0]), 600)
    d2 = 1.8 * rng.chisquare(dof, 600)
    kept = d2 <= gates
    d2, gates = d2[kept], gates[kept]
    grid = np.exp(np.linspace(np.log(0.5), np.log(6.0), 4001))
    log_likelihood = [np.sum(chi2.logpdf(d2 / s, dof) - np.log(s) - chi2.logcdf(gates / s, dof)) for s in grid]
    best = grid[int(np.argmax(log_likelihood))]
    assert fit_truncated_scale(d2, gates, dof) == pytest.approx(best, rel=1e-3)


def test_the_scale_is_one_until_enough_pairs_and_follows_the_gates_in_force():
    rng = np.random.default_rng(5)
    scale = DisagreementScale(min_pairs=20)
    scale.add(9.0 * rng.chisquare(2, 19).clip(max=GATE / 9.0), GATE)
    assert scale.scale == 1.0 and len(scale) == 19
    for _ in range(40):  # each batch gated at the quantile times the scale in force
        gate = GATE * scale.scale
        d2 = 9.0 * rng.chisquare(2, 10)
        scale.add(d2[d2 <= gate], gate)
    assert 6.0 < scale.scale < 13.0


def _toolbox(sensor_sigma_factor: float):
    world = simulate(ToolboxWorldConfig(), seed=3)
    sensor = world.sensor
    stated = dataclasses.replace(sensor, sigma_range=sensor.sigma_range * sensor_sigma_factor,
                                 sigma_bearing=sensor.sigma_bearing * sensor_sigma_factor)
    return dataclasses.replace(world, sensor=stated)


def _run_keeping_the_matcher(world, config: dict):
    """Run submap nn with ``config`` and return the run's matcher and result."""
    matchers = []
    original = submap_estimator.SubmapMatcher

    class Recording(original):
        def __init__(self, *args, **kwargs):
            super().__init__(*args, **kwargs)
            matchers.append(self)

    submap_estimator.SubmapMatcher = Recording
    try:
        result = run("submap", world, {"local": {"association": {"mode": "nn"}}, "smooth_paths": False,
                                       "covariances": False, "relocalisation": {"enabled": False}, **config})
    finally:
        submap_estimator.SubmapMatcher = original
    return matchers[-1], result


def _scale_and_matches(world, calibrate: bool):
    # only the consecutive matching is under test: no refinement, loop closure or final solve
    matcher, result = _run_keeping_the_matcher(world, {
        "refine_submaps": False, "final_batch": False,
        "loop_closure": {"calibrate_scale": calibrate, "enabled": False}})
    return matcher.disagreement.scale, result.diagnostics["consecutive_matches"]


def test_stated_noise_that_is_right_gives_a_scale_near_one():
    scale, _ = _scale_and_matches(_toolbox(1.0), calibrate=True)
    assert 0.5 < scale < 2.0


def test_stated_noise_too_small_is_measured_and_the_consecutive_gate_widens():
    """Sensor σ stated 3× too small: the consecutive disagreement is several times its stated
    covariance, and with the measured factor more of the shared landmarks are paired."""
    world = _toolbox(1 / 3)
    scale, calibrated = _scale_and_matches(world, calibrate=True)
    _, stated = _scale_and_matches(world, calibrate=False)
    assert scale > 2.0
    assert calibrated > stated


def _odometry_stated(world, factor: float):
    motion = dataclasses.replace(world.motion, sigma_v=world.motion.sigma_v * factor,
                                 sigma_steer=world.motion.sigma_steer * factor)
    return dataclasses.replace(world, motion=motion)


def _prior_scale(world, calibrate: bool):
    return _run_keeping_the_matcher(world, {"loop_closure": {"calibrate_prior": calibrate}})


@pytest.fixture(scope="module")
def toolbox_two_laps():
    return simulate(ToolboxWorldConfig(loops=2), seed=3)


def test_odometry_stated_too_small_is_measured_in_the_loop_closures_prior(toolbox_two_laps):
    """Odometry σ stated right, then 1/3 of the truth (the chain's odometry covariance 9× too
    small). The submaps' end poses are mostly fixed by their landmarks, so the chain is not 9×
    overconfident, and the fit sees only what the matcher let through under the too-tight
    prior; still, the fitted factor about doubles (measured 0.66 → 1.26; the prior in use is
    never narrowed, so it is 1.0 → 1.26)."""
    right, _ = _prior_scale(toolbox_two_laps, calibrate=True)
    small, _ = _prior_scale(_odometry_stated(toolbox_two_laps, 1 / 3), calibrate=True)
    for matcher in (right, small):
        assert len(matcher.prior_fit) >= matcher.prior_fit.min_pairs  # the fit is in force
        assert matcher.prior_scale == max(1.0, matcher.prior_fit.scale)  # the prior is only ever widened
    assert 0.3 < right.prior_fit.scale < 2.0
    assert small.prior_fit.scale > 1.6 * right.prior_fit.scale


def test_without_calibration_the_prior_scale_stays_one(toolbox_two_laps):
    matcher, _ = _prior_scale(_odometry_stated(toolbox_two_laps, 1 / 3), calibrate=False)
    assert matcher.prior_scale == 1.0 and len(matcher.prior_fit) > 0
