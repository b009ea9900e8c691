"""The variance factor of consecutive submaps' disagreement (estimators/submap/calibration.py):
the truncated maximum-likelihood fit against samples of known scale, and the estimator on a
simulated world whose stated sensor noise is right or too small."""

import dataclasses

import numpy as np
import pytest
from scipy.stats import chi2

from submap_slam.datasets import ToolboxWorldConfig, simulate
from submap_slam.estimators.submap import estimator as submap_estimator
from submap_slam.estimators.submap.calibration import DisagreementScale, fit_truncated_scale
from submap_slam.runner import run

GATE = chi2.ppf(0.999, 2)


@pytest.mark.parametrize("scale", [0.25, 1.0, 10.0])
def test_the_truncated_fit_recovers_the_scale_of_gated_samples(scale):
    """Samples of s·χ²₂ kept only below the stated 0.999 gate: at s = 10 half of them are cut,
    and their plain mean / 2 says 2.9; the truncated fit says 10 within its standard error."""
    rng = np.random.default_rng(int(scale * 100))
    d2 = scale * rng.chisquare(2, 4000)
    kept = d2[d2 <= GATE]
    estimate = fit_truncated_scale(kept, np.full(len(kept), GATE))
    tolerance = 4.0 / np.sqrt(len(kept)) + (0.1 if scale > 1 else 0.0)  # the cut samples carry less
    assert abs(estimate / scale - 1.0) < tolerance
    if scale == 10.0:
        assert np.mean(kept) / 2 < 0.4 * scale  # what an untruncated estimate would say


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


def _scale_and_matches(world, calibrate: bool):
    matchers = []
    original = submap_estimator.SubmapMatcher

    class Recording(original):
        def __init__(self, *args, **kwargs):
            super().__init__(*args, **kwargs)
            matchers.append(self)

    submap_estimator.SubmapMatcher = Recording
    try:
        # only the consecutive matching is under test: no refinement, loop closure or final solve
        result = run("submap", world, {
            "local": {"association": {"mode": "nn"}}, "smooth_paths": False, "covariances": False,
            "refine_submaps": False, "final_batch": False, "relocalisation": {"enabled": False},
            "loop_closure": {"calibrate_scale": calibrate, "enabled": False}})
    finally:
        submap_estimator.SubmapMatcher = original
    return matchers[-1].disagreement.scale, result.diagnostics["consecutive_matches"]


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
