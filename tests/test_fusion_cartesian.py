"""Cartesian detections as GTSAM factors (:mod:`submap_slam.fusion.slam_factors`): the compiled
``DeltaFactor`` against the Python factor of the same error, the first-order bearing-range
factor's noise by hand, and the ``isam2`` method with each model against the batch optimum."""

import math

import gtsam
import numpy as np
import pytest

from submap_slam.estimators import EstimatorSetup
from submap_slam.estimators.batch import BatchEstimator
from submap_slam.estimators.isam2 import ISAM2Estimator
from submap_slam.fusion.conversions import landmark_key, pose_key
from submap_slam.fusion.slam_factors import (MIN_BEARING_RANGE, cartesian_bearing_range_factors,
                                             cartesian_detection_factors, cartesian_factor, measurement_noise)
from submap_slam.models import CarModel, CartesianSensor
from submap_slam.stream import Observations, Step

X, L = pose_key(3), landmark_key(7)


def _values(pose, point):
    values = gtsam.Values()
    values.insert(X, gtsam.Pose2(*pose))
    values.insert(L, np.asarray(point, dtype=float))
    return values


@pytest.mark.parametrize("pose, point", [((1.0, 2.0, 0.3), (3.0, 4.0)), ((-2.0, 0.5, -2.9), (-6.0, 1.0)),
                                          ((0.0, 0.0, 1.2), (0.5, -7.0))])
def test_delta_factor_is_the_python_factor_compiled(pose, point):
    sensor = CartesianSensor(0.4, 0.3)
    z = np.array([[2.0, 1.0]])
    (delta,) = cartesian_detection_factors("delta", sensor, [X], [L], z)
    python = cartesian_factor([X], [L], z, measurement_noise(sensor, 1))
    assert type(delta).__name__ == "DeltaFactor"
    values = _values(pose, point)
    assert delta.error(values) == pytest.approx(python.error(values), rel=1e-12)
    A_delta, b_delta = delta.linearize(values).jacobian()
    A_python, b_python = python.linearize(values).jacobian()
    np.testing.assert_allclose(A_delta, A_python, atol=1e-12)
    np.testing.assert_allclose(b_delta, b_python, atol=1e-12)


def test_bearing_range_noise_is_propagated_to_first_order_by_hand():
    # isotropic σ = 0.5 at (3, 4): r = 5, σ_bearing = σ/r = 0.1 rad, σ_range = σ = 0.5 m
    (f,) = cartesian_bearing_range_factors(CartesianSensor(0.5, 0.5), [X], [L], np.array([[3.0, 4.0]]))
    assert f.measured().bearing().theta() == pytest.approx(math.atan2(4, 3))
    assert f.measured().range() == pytest.approx(5.0)
    np.testing.assert_allclose(f.noiseModel().sigmas(), [0.1, 0.5])
    # σx = 0.4, σy = 0.3 at (0, 2): x moves the bearing by dx / 2, y the range: σ_b 0.2 rad, σ_r 0.3 m
    (f,) = cartesian_bearing_range_factors(CartesianSensor(0.4, 0.3), [X], [L], np.array([[0.0, 2.0]]))
    np.testing.assert_allclose(f.noiseModel().covariance(), np.diag([0.04, 0.09]), atol=1e-12)


def test_bearing_range_error_matches_the_cartesian_error_near_the_measurement():
    sensor = CartesianSensor(0.5, 0.5)
    z = np.array([[6.0, -2.5]])
    (f,) = cartesian_bearing_range_factors(sensor, [X], [L], z)
    exact = cartesian_factor([X], [L], z, measurement_noise(sensor, 1))
    pose = np.array([1.0, 2.0, 0.4])
    c, s = math.cos(pose[2]), math.sin(pose[2])
    seen_at = pose[:2] + np.array([[c, -s], [s, c]]) @ z[0]
    for offset in ([0.01, 0.0], [0.0, -0.01], [0.007, 0.007]):
        values = _values(pose, seen_at + np.array(offset))
        assert f.error(values) == pytest.approx(exact.error(values), rel=2e-3)  # ½ dᵀR⁻¹d = 2e-4
        assert exact.error(values) == pytest.approx(0.5 * np.dot(offset, offset) / 0.25, rel=1e-9)


def test_a_detection_at_the_robot_keeps_the_exact_factor():
    z = np.array([[0.5 * MIN_BEARING_RANGE, 0.0], [3.0, 1.0]])
    factors = cartesian_bearing_range_factors(CartesianSensor(), [X, X], [L, landmark_key(8)], z)
    assert sorted(type(f).__name__ for f in factors) == ["BearingRangeFactor2D", "CustomFactor"]


def test_an_unknown_model_is_named():
    with pytest.raises(ValueError, match="'polar'.*delta, bearing_range"):
        cartesian_detection_factors("polar", CartesianSensor(), [X], [L], np.zeros((1, 2)))


# --------------------------------------------------------------------------- isam2 with each model


@pytest.fixture(scope="module")
def cartesian_world():
    """A car among 10 landmarks seen as noisy points (σ 0.3 m), 80 steps, seed 3."""
    motion, sensor = CarModel(wheelbase=2.0), CartesianSensor(0.3, 0.3, max_range=100)
    rng = np.random.default_rng(3)
    landmarks = rng.uniform(-15, 15, (10, 2))
    pose, steps = np.array([1.0, -2.0, 0.4]), []
    for k in range(80):
        u = np.array([3.0, 0.3 * math.sin(0.1 * k)])
        pose = motion.predict(pose, u, 0.2)
        seen = np.flatnonzero(rng.random(10) < 0.5)
        z = sensor.observe(pose, landmarks[seen]) + rng.normal(0, 0.3, (len(seen), 2))
        u_noisy = u + rng.normal(0, [0.05, 0.01])
        steps.append(Step(0.2 * (k + 1), 0.2, u_noisy, Observations(z[:, 0].copy(), z[:, 1].copy(), seen)))
    setup = EstimatorSetup(motion, sensor, np.array([1.0, -2.0, 0.4]), np.zeros((3, 3)))
    batch = BatchEstimator(setup, {"initialisation": "odometry"})
    for step in steps:
        batch.process(step)
    batch.finalize()
    return setup, steps, batch


def _isam2(setup, steps, model):
    est = ISAM2Estimator(setup, {"cartesian_model": model})
    for step in steps:
        est.process(step)
    est.finalize()
    return est


def test_isam2_delta_reaches_the_batch_optimum_and_bearing_range_only_near_it(cartesian_world):
    setup, steps, batch = cartesian_world
    ref_poses, ref_covs = batch.trajectory()
    delta, bearing_range = _isam2(setup, steps, "delta"), _isam2(setup, steps, "bearing_range")
    assert delta.diagnostics()["final_error"] == pytest.approx(batch.diagnostics()["final_error"], rel=1e-8)
    poses, covs = delta.trajectory()
    np.testing.assert_allclose(poses, ref_poses, atol=1e-6)
    np.testing.assert_allclose(covs, ref_covs, rtol=1e-4, atol=1e-10)
    gap = np.abs(bearing_range.trajectory()[0][:, :2] - ref_poses[:, :2]).max()
    assert 1e-4 < gap < 0.3  # a first-order approximation: near the optimum, not at it
