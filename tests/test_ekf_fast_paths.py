"""The few-operation paths of the EKF step (submap_slam/ekf.py, models.py): both update paths
(the compiled kernel at local-map sizes, gathered columns above) against the textbook dense update, the fused
``linearise`` against ``observe``/``jacobians``, the batched innovation covariances against
``H P Hᵀ + R``, and a failed update leaving the state untouched."""

import numpy as np
import pytest

import submap_slam.ekf as ekf_module
from submap_slam.ekf import EKFSlam
from submap_slam.models import CartesianSensor, RangeBearingSensor

SENSORS = [RangeBearingSensor(0.2, 0.02), CartesianSensor(0.15, 0.25)]


def random_filter(rng, sensor, n_landmarks=7):
    """An EKF with a random pose, landmarks 2-15 m away and a random SPD covariance."""
    ekf = EKFSlam(np.array([0.5, -1.0, 2.9]), np.zeros((3, 3)), capacity=2)
    r, b = rng.uniform(2, 15, n_landmarks), rng.uniform(-3, 3, n_landmarks)
    xy = np.column_stack([0.5 + r * np.cos(2.9 + b), -1.0 + r * np.sin(2.9 + b)])
    ekf.augment(RangeBearingSensor(), RangeBearingSensor.observe(ekf.x[:3], xy), np.arange(n_landmarks))
    A = rng.normal(size=(ekf.dim, ekf.dim))
    ekf.P[:] = A @ A.T / ekf.dim + 0.01 * np.eye(ekf.dim)
    return ekf


def dense_H(ekf, sensor, slots):
    """``(2m, dim)`` Jacobian of the stacked observations of ``slots``, written out row by row."""
    lm = ekf.x[3:].reshape(-1, 2)[slots]
    H_p, H_l = sensor.jacobians(ekf.x[:3], lm)
    H = np.zeros((2 * len(slots), ekf.dim))
    for j, s in enumerate(slots):
        H[2 * j : 2 * j + 2, :3] = H_p[j]
        H[2 * j : 2 * j + 2, 3 + 2 * s : 5 + 2 * s] = H_l[j]
    return H


@pytest.mark.parametrize("sensor", SENSORS, ids=["range-bearing", "cartesian"])
@pytest.mark.parametrize("kernel_limit", [0, 10**6], ids=["gathered", "kernel"])
def test_both_update_paths_equal_the_textbook_update(monkeypatch, sensor, kernel_limit):
    monkeypatch.setattr(ekf_module, "_KERNEL_MAX", kernel_limit)
    rng = np.random.default_rng(3)
    ekf = random_filter(rng, sensor)
    slots = np.array([5, 0, 2, 6])
    lm = ekf.x[3:].reshape(-1, 2)[slots]
    z = sensor.observe(ekf.x[:3], lm) + rng.normal(0, 0.05, (4, 2))
    x0, P0 = ekf.x.copy(), ekf.P.copy()
    H = dense_H(ekf, sensor, slots)
    nu = sensor.residual(z, sensor.observe(x0[:3], lm)).reshape(-1)
    S = H @ P0 @ H.T + np.kron(np.eye(4), sensor.R)
    K = P0 @ H.T @ np.linalg.inv(S)
    x_ref, P_ref = x0 + K @ nu, (np.eye(len(x0)) - K @ H) @ P0
    x_ref[2] = (x_ref[2] + np.pi) % (2 * np.pi) - np.pi
    nis = ekf.update(sensor, slots, z)
    np.testing.assert_allclose(ekf.x, x_ref, atol=1e-10)
    np.testing.assert_allclose(ekf.P, P_ref, atol=1e-10)
    assert nis == pytest.approx(nu @ np.linalg.solve(S, nu), rel=1e-10)


@pytest.mark.parametrize("sensor", SENSORS, ids=["range-bearing", "cartesian"])
def test_linearise_is_observe_and_jacobians_side_by_side(sensor):
    pose = np.array([1.0, 2.0, -2.5])
    lm = np.array([[4.0, 6.0], [-3.0, 1.5], [1.0, -7.0]])
    z_hat, H = sensor.linearise(pose, lm)
    H_p, H_l = sensor.jacobians(pose, lm)
    np.testing.assert_allclose(z_hat, sensor.observe(pose, lm), rtol=0, atol=1e-15)
    np.testing.assert_array_equal(H[:, :, :3], H_p)
    np.testing.assert_array_equal(H[:, :, 3:], H_l)


@pytest.mark.parametrize("sensor", SENSORS, ids=["range-bearing", "cartesian"])
def test_predicted_innovation_covariances_are_H_P_Ht_plus_R(sensor):
    ekf = random_filter(np.random.default_rng(4), sensor)
    slots = np.array([3, 1, 6])
    z_hat, S, H_p, H_l = ekf.predicted_observations(sensor, slots)
    H = dense_H(ekf, sensor, slots)
    for j in range(3):
        Hj = H[2 * j : 2 * j + 2]
        np.testing.assert_allclose(S[j], Hj @ ekf.P @ Hj.T + sensor.R, rtol=1e-12, atol=1e-14)
    np.testing.assert_allclose(z_hat, sensor.observe(ekf.x[:3], ekf.x[3:].reshape(-1, 2)[slots]), atol=1e-15)
    assert H_p.shape == (3, 2, 3) and H_l.shape == (3, 2, 2)


@pytest.mark.parametrize("kernel_limit", [0, 10**6], ids=["gathered", "kernel"])
@pytest.mark.parametrize("failure", ["non-finite innovation", "S not positive definite"])
def test_failed_update_raises_and_leaves_the_state_unchanged(monkeypatch, kernel_limit, failure):
    monkeypatch.setattr(ekf_module, "_KERNEL_MAX", kernel_limit)
    sensor = RangeBearingSensor(0.2, 0.02)
    ekf = random_filter(np.random.default_rng(5), sensor)
    if failure == "S not positive definite":
        ekf.P[:] *= -100.0
    x0, P0 = ekf.x.copy(), ekf.P.copy()
    z = np.array([[np.nan, 0.1]]) if failure == "non-finite innovation" else np.array([[5.0, 0.1]])
    with pytest.raises(np.linalg.LinAlgError):
        ekf.update(sensor, np.array([2]), z)
    np.testing.assert_array_equal(ekf.x, x0)
    np.testing.assert_array_equal(ekf.P, P0)


def test_slots_of_labels_and_read_only_noise():
    ekf = EKFSlam(np.zeros(3), np.zeros((3, 3)))
    ekf.augment(RangeBearingSensor(), np.array([[3.0, 0.1], [4.0, -0.2], [5.0, 1.0]]), np.array([40, 7, 12]))
    ekf.remove(np.array([0]))  # slots renumber: 7 → 0, 12 → 1
    np.testing.assert_array_equal(ekf.slots_of(np.array([12, 40, 7, 99])), [1, -1, 0, -1])
    sensor = RangeBearingSensor(0.3, 0.01)
    np.testing.assert_array_equal(sensor.R, np.diag([0.09, 0.0001]))
    with pytest.raises(ValueError):
        sensor.R[0, 0] = 1.0  # shared by every caller: must not be changed in place
