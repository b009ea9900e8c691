"""The fused calls of the local EKF step (submap_slam/models.py, ekf.py, association/) against the
separate calls they replace: ``innovation`` = ``residual(z, linearise)``, ``initialise`` =
``inverse`` + ``inverse_jacobians``, ``propagate`` = ``predict`` + ``jacobians``; an update given the
association's linearisation equals one that computes its own; known association's single pass;
the cached noise covariances; the angle wrap on its edge cases."""

import math

import numpy as np
import pytest

from submap_slam.association import AssociationConfig, KnownAssociator, NearestNeighbourAssociator
from submap_slam.ekf import EKFSlam
from submap_slam.geometry import wrap_angle
from submap_slam.models import (
    AckermannLaserModel,
    CarModel,
    CartesianSensor,
    OdometryModel,
    RangeBearingSensor,
    TurnThenMoveModel,
    UnicycleModel,
)
from submap_slam.stream import UNKNOWN_ID

SENSORS = [RangeBearingSensor(0.2, 0.02), CartesianSensor(0.15, 0.25)]
MOTIONS = [UnicycleModel(), TurnThenMoveModel(), CarModel(), AckermannLaserModel(), OdometryModel()]
POSE = np.array([1.0, 2.0, -2.5])
LANDMARKS = np.array([[4.0, 6.0], [-3.0, 1.5], [1.0, -7.0], [-2.0, 2.2]])


def filter_with_landmarks(rng, n=8):
    """An EKF at a pose near the origin with ``n`` landmarks 3-12 m around it and a random SPD covariance."""
    ekf = EKFSlam(np.array([0.3, -0.2, 0.7]), np.zeros((3, 3)), capacity=2)
    z = np.column_stack([rng.uniform(3, 12, n), rng.uniform(-3, 3, n)])
    ekf.augment(RangeBearingSensor(), z, np.arange(n))
    A = rng.normal(size=(ekf.dim, ekf.dim))
    ekf.P[:] = 1e-3 * (A @ A.T) / ekf.dim + 1e-4 * np.eye(ekf.dim)
    return ekf


@pytest.mark.parametrize("sensor", SENSORS, ids=["range-bearing", "cartesian"])
def test_innovation_is_the_residual_of_linearise(sensor):
    z = sensor.observe(POSE, LANDMARKS) + np.array([[0.1, 0.05], [-0.2, 3.1], [0.0, -3.1], [0.3, 0.0]])
    nu, H = sensor.innovation(POSE, z, LANDMARKS)
    z_hat, H_ref = sensor.linearise(POSE, LANDMARKS)
    np.testing.assert_allclose(nu, sensor.residual(z, z_hat), rtol=0, atol=1e-14)
    np.testing.assert_array_equal(H, H_ref)
    if isinstance(sensor, RangeBearingSensor):  # the bearing residuals stay wrapped
        assert np.all(np.abs(nu[:, 1]) <= math.pi)


@pytest.mark.parametrize("sensor", SENSORS, ids=["range-bearing", "cartesian"])
def test_initialise_is_inverse_and_its_jacobians(sensor):
    z = np.array([[3.0, 0.4], [5.5, -2.9], [0.7, 3.0]])
    xy, G_p, G_z = sensor.initialise(POSE, z)
    np.testing.assert_array_equal(xy, sensor.inverse(POSE, z))
    G_p_ref, G_z_ref = sensor.inverse_jacobians(POSE, z)
    np.testing.assert_array_equal(G_p, G_p_ref)
    np.testing.assert_array_equal(G_z, G_z_ref)


@pytest.mark.parametrize("motion", MOTIONS, ids=lambda m: type(m).__name__)
def test_propagate_is_predict_and_jacobians(motion):
    u = np.array([2.0, 0.3, 0.05])[: motion.control_dim]
    pose, G, V = motion.propagate(POSE, u, 0.1)
    np.testing.assert_array_equal(pose, motion.predict(POSE, u, 0.1))
    G_ref, V_ref = motion.jacobians(POSE, u, 0.1)
    np.testing.assert_array_equal(G, G_ref)
    np.testing.assert_array_equal(V, V_ref)


@pytest.mark.parametrize("motion", MOTIONS[:4], ids=lambda m: type(m).__name__)
def test_constant_noise_covariances_are_shared_and_read_only(motion):
    Q = motion.noise_cov(np.array([1.0, 0.1]), 0.1)
    assert Q is motion.noise_cov(np.array([3.0, -0.2]), 0.5)
    sigmas = [getattr(motion, name) for name in ("sigma_v", "sigma_omega", "sigma_steer") if hasattr(motion, name)]
    np.testing.assert_array_equal(Q, np.diag(np.square(sigmas)))
    with pytest.raises(ValueError):
        Q[0, 0] = 1.0


def test_update_with_the_association_linearisation_equals_its_own():
    rng = np.random.default_rng(11)
    sensor = RangeBearingSensor(0.1, 0.01)
    ekf = filter_with_landmarks(rng)
    slots = np.array([6, 1, 4])
    z = sensor.observe(ekf.x[:3], ekf.landmarks()[slots]) + rng.normal(0, [0.1, 0.01], (3, 2))
    other = EKFSlam(ekf.pose, ekf.pose_cov, capacity=2)
    other.augment(sensor, np.ones((ekf.num_landmarks, 2)), np.arange(ekf.num_landmarks))
    other.x[:], other.P[:] = ekf.x, ekf.P
    z_hat, H, _ = ekf.linearised(sensor, slots)
    nis_given = ekf.update(sensor, slots, z, (sensor.residual(z, z_hat), H))
    nis_own = other.update(sensor, slots, z)
    np.testing.assert_allclose(ekf.x, other.x, rtol=0, atol=1e-12)
    np.testing.assert_allclose(ekf.P, other.P, rtol=0, atol=1e-14)
    assert nis_given == pytest.approx(nis_own, rel=1e-12)


def test_nearest_neighbour_hands_over_the_matched_pairs_linearisation():
    rng = np.random.default_rng(12)
    sensor = RangeBearingSensor(0.1, 0.01, max_range=40.0)
    ekf = filter_with_landmarks(rng)
    truth = ekf.landmarks()[[5, 2, 7]]
    z = np.vstack([sensor.observe(ekf.x[:3], truth) + rng.normal(0, [0.05, 0.005], (3, 2)), [[25.0, 1.0]]])
    a = NearestNeighbourAssociator(AssociationConfig(mode="nn")).associate(ekf, sensor, z, np.full(4, UNKNOWN_ID))
    order = np.argsort(a.matched_obs)
    np.testing.assert_array_equal(a.matched_obs[order], [0, 1, 2])
    np.testing.assert_array_equal(a.matched_slots[order], [5, 2, 7])
    nu, H = a.linearisation
    z_hat, H_ref = sensor.linearise(ekf.x[:3], ekf.landmarks()[a.matched_slots])
    np.testing.assert_allclose(nu, sensor.residual(z[a.matched_obs], z_hat), rtol=0, atol=1e-14)
    np.testing.assert_array_equal(H, H_ref)


def test_known_association_in_one_pass():
    ekf = EKFSlam(np.zeros(3), np.zeros((3, 3)))
    ekf.augment(RangeBearingSensor(), np.array([[3.0, 0.1], [4.0, -0.2]]), np.array([40, 7]))
    ids = np.array([7, 99, UNKNOWN_ID, 99, 40, 12, 7])
    a = KnownAssociator(AssociationConfig(mode="known")).associate(ekf, RangeBearingSensor(), np.ones((7, 2)), ids)
    np.testing.assert_array_equal(a.matched_obs, [0, 4, 6])  # an id seen twice in one scan matches twice
    np.testing.assert_array_equal(a.matched_slots, [1, 0, 1])
    np.testing.assert_array_equal(a.new_obs, [1, 5])  # the first of the two 99s; clutter is dropped
    np.testing.assert_array_equal(a.new_labels, [99, 12])
    assert all(arr.dtype == np.int64 for arr in (a.matched_obs, a.matched_slots, a.new_obs, a.new_labels))


def test_wrap_angle_on_its_edge_cases():
    two_pi = 2.0 * math.pi
    angles = np.array([math.pi, -math.pi, 3 * math.pi, -3 * math.pi, 7.0, -7.0, 1e-17, -1e-17, 0.0, -0.5])
    expected = [-math.pi, -math.pi, -math.pi, -math.pi, 7.0 - two_pi, two_pi - 7.0, 0.0, 0.0, 0.0, -0.5]
    np.testing.assert_allclose(wrap_angle(angles), expected, rtol=0, atol=1e-15)
    near = wrap_angle(np.array([np.nextafter(math.pi, 0.0), np.nextafter(-math.pi, 0.0), 1e3, -1e3]))
    assert np.all((near >= -math.pi) & (near < math.pi))  # [-π, π) even where rounding reaches 2π
    assert wrap_angle(np.array(math.pi)) == -math.pi and isinstance(wrap_angle(np.array(3.0)), float)
    assert np.isnan(wrap_angle(np.array([np.nan]))[0])
