"""EKF-SLAM filter steps against independent dense formulas and the linear Kalman filter."""

import numpy as np
import pytest

from submap_slam.ekf import EKFSlam
from submap_slam.models import CartesianSensor, OdometryModel, RangeBearingSensor, UnicycleModel


def random_filter(rng, n_landmarks=6):
    """An EKF with a random pose, random landmarks and a random SPD covariance."""
    ekf = EKFSlam(np.array([1.0, -2.0, 0.4]), np.zeros((3, 3)), capacity=2)
    ekf.augment(RangeBearingSensor(), np.column_stack([rng.uniform(2, 20, n_landmarks), rng.uniform(-3, 3, n_landmarks)]),
                np.arange(n_landmarks))
    A = rng.normal(size=(ekf.dim, ekf.dim))
    ekf.P[:] = A @ A.T / ekf.dim + 0.01 * np.eye(ekf.dim)
    return ekf


def dense_jacobian_update(x, P, H, nu, R):
    """Textbook EKF update with a dense H and an explicit gain (independent reference)."""
    S = H @ P @ H.T + R
    K = P @ H.T @ np.linalg.inv(S)
    return x + K @ nu, (np.eye(len(x)) - K @ H) @ P


def reference_update(ekf, sensor, slots, z):
    """The dense update of ``ekf`` with ``z`` of ``slots``: ``(x, P, H, ν, R)``, ``ekf`` untouched."""
    x0, P0 = ekf.x.copy(), ekf.P.copy()
    lm = x0[3:].reshape(-1, 2)[slots]
    H = np.zeros((2 * len(slots), ekf.dim))
    H_p, H_l = sensor.jacobians(x0, lm)
    for j, s in enumerate(slots):
        H[2 * j : 2 * j + 2, :3] = H_p[j]
        H[2 * j : 2 * j + 2, 3 + 2 * s : 5 + 2 * s] = H_l[j]
    nu = sensor.residual(z, sensor.observe(x0, lm)).reshape(-1)
    R = np.kron(np.eye(len(slots)), sensor.R)
    return (*dense_jacobian_update(x0, P0, H, nu, R), H, nu, R)


def test_update_equals_dense_textbook_update():
    rng = np.random.default_rng(1)
    ekf = random_filter(rng)
    sensor = RangeBearingSensor(0.2, 0.02)
    slots = np.array([4, 1, 3])
    z = sensor.observe(ekf.x, ekf.x[3:].reshape(-1, 2)[slots]) + rng.normal(0, 0.1, (3, 2))
    P0 = ekf.P.copy()
    x_ref, P_ref, H, nu, R = reference_update(ekf, sensor, slots, z)
    nis = ekf.update(sensor, slots, z)
    np.testing.assert_allclose(ekf.x, x_ref, atol=1e-10)
    np.testing.assert_allclose(ekf.P, P_ref, atol=1e-10)
    assert nis == pytest.approx(nu @ np.linalg.solve(H @ P0 @ H.T + R, nu))
    assert np.abs(ekf.P - ekf.P.T).max() <= 1e-14 * np.abs(ekf.P).max(), "the update must keep P symmetric"


def test_predict_touches_only_robot_rows_and_columns():
    rng = np.random.default_rng(2)
    ekf = random_filter(rng)
    motion = UnicycleModel(0.1, 0.05)
    P0, x0 = ekf.P.copy(), ekf.x.copy()
    u, dt = np.array([1.5, 0.3]), 0.2
    ekf.predict(motion, u, dt, motion.noise_cov(u, dt))
    assert np.array_equal(ekf.P[3:, 3:], P0[3:, 3:])
    assert np.array_equal(ekf.x[3:], x0[3:])
    G, V = motion.jacobians(x0[:3], u, dt)
    F = np.eye(ekf.dim)
    F[:3, :3] = G
    Vfull = np.zeros((ekf.dim, 2))
    Vfull[:3] = V
    np.testing.assert_allclose(ekf.P, F @ P0 @ F.T + Vfull @ motion.noise_cov(u, dt) @ Vfull.T, atol=1e-12)
    np.testing.assert_allclose(ekf.x[:3], motion.predict(x0[:3], u, dt))


def test_augment_equals_dense_linearised_transform():
    rng = np.random.default_rng(3)
    ekf = random_filter(rng, n_landmarks=3)
    sensor = RangeBearingSensor(0.3, 0.05)
    x0, P0 = ekf.x.copy(), ekf.P.copy()
    z = np.array([[5.0, 0.3], [12.0, -2.0]])
    slots = ekf.augment(sensor, z, np.array([10, 11]))
    assert slots.tolist() == [3, 4] and ekf.slot_of(11) == 4
    G_p, G_z = sensor.inverse_jacobians(x0[:3], z)
    d = len(x0)
    T = np.zeros((d + 4, d))  # ∂[x; l_new]/∂x
    T[:d, :d] = np.eye(d)
    T[d:, :3] = G_p.reshape(4, 3)
    W = np.zeros((d + 4, 4))  # ∂[x; l_new]/∂z
    W[d:d + 2, :2], W[d + 2:, 2:] = G_z[0], G_z[1]
    P_ref = T @ P0 @ T.T + W @ np.kron(np.eye(2), sensor.R) @ W.T
    np.testing.assert_allclose(ekf.P, P_ref, atol=1e-12)
    np.testing.assert_allclose(ekf.x[d:], sensor.inverse(x0[:3], z).reshape(-1))


def test_remove_drops_rows_and_keeps_labels():
    rng = np.random.default_rng(4)
    ekf = random_filter(rng, n_landmarks=5)
    P0, x0 = ekf.P.copy(), ekf.x.copy()
    ekf.remove(np.array([1, 3]))
    keep = [0, 1, 2, 3, 4, 7, 8, 11, 12]
    np.testing.assert_array_equal(ekf.P, P0[np.ix_(keep, keep)])
    np.testing.assert_array_equal(ekf.x, x0[keep])
    assert ekf.labels.tolist() == [0, 2, 4] and ekf.slot_of(4) == 2 and ekf.slot_of(1) is None


class LinearKalmanFilter:
    """Dense linear KF on [x, y, landmarks]: the reference the EKF must equal on a linear toy."""

    def __init__(self, p0):
        self.x, self.P = np.array(p0, float), np.zeros((2, 2))

    def predict(self, u, Q):
        self.x[:2] += u
        self.P[:2, :2] += Q

    def augment(self, z, R):
        d = len(self.x)
        T = np.vstack([np.eye(d), np.hstack([np.eye(2), np.zeros((2, d - 2))])])
        self.x = np.concatenate([self.x, self.x[:2] + z])
        self.P = T @ self.P @ T.T
        self.P[d:, d:] += R

    def update(self, j, z, R):
        H = np.zeros((2, len(self.x)))
        H[:, :2], H[:, 2 + 2 * j : 4 + 2 * j] = -np.eye(2), np.eye(2)
        S = H @ self.P @ H.T + R
        K = self.P @ H.T @ np.linalg.inv(S)
        self.x = self.x + K @ (z - H @ self.x)
        self.P = (np.eye(len(self.x)) - K @ H) @ self.P


def test_equals_linear_kalman_filter_on_a_linear_gaussian_toy():
    """Heading fixed at 0 with zero variance: odometry and Cartesian sightings are linear."""
    rng = np.random.default_rng(5)
    Q = np.diag([0.04, 0.09, 0.0])
    motion = OdometryModel(default_cov=Q)
    sensor = CartesianSensor(0.3, 0.2, max_range=100)
    ekf = EKFSlam(np.array([0.0, 0.0, 0.0]), np.zeros((3, 3)))
    kf = LinearKalmanFilter([0.0, 0.0])
    landmarks = rng.uniform(-10, 10, (4, 2))
    for k in range(30):
        u = np.array([rng.normal(0.5, 0.2), rng.normal(0, 0.2), 0.0])
        ekf.predict(motion, u, 1.0, Q)
        kf.predict(u[:2], Q[:2, :2])
        j = k % 4
        z = landmarks[j] - kf.x[:2] + rng.normal(0, 0.2, 2)
        if k < 4:
            ekf.augment(sensor, z[None], np.array([j]))
            kf.augment(z, sensor.R)
        else:
            ekf.update(sensor, np.array([j]), z[None])
            kf.update(j, z, sensor.R)
        keep = [0, 1] + list(range(3, ekf.dim))
        np.testing.assert_allclose(ekf.x[keep], kf.x, atol=1e-9)
        np.testing.assert_allclose(ekf.P[np.ix_(keep, keep)], kf.P, atol=1e-9)
        assert ekf.x[2] == 0.0 and np.all(ekf.P[2] == 0.0)


def test_covariance_stays_symmetric_positive_semidefinite_over_many_steps():
    rng = np.random.default_rng(6)
    motion, sensor = UnicycleModel(0.1, 0.05), RangeBearingSensor(0.1, 0.02, max_range=50)
    landmarks = rng.uniform(-20, 20, (25, 2))
    ekf = EKFSlam(np.zeros(3), np.zeros((3, 3)), capacity=1)
    true_pose = np.zeros(3)
    for k in range(200):
        u = np.array([1.0, 0.2])
        true_pose = motion.predict(true_pose, u, 0.1)
        ekf.predict(motion, u + rng.normal(0, [0.1, 0.05]), 0.1, motion.noise_cov(u, 0.1))
        z = sensor.observe(true_pose, landmarks) + rng.normal(0, [0.1, 0.02], (25, 2))
        if k == 0:
            ekf.augment(sensor, z, np.arange(25))
        else:
            seen = rng.choice(25, 5, replace=False)
            ekf.update(sensor, seen, z[seen])
        assert np.abs(ekf.P - ekf.P.T).max() <= 1e-13 * np.abs(ekf.P).max()
        assert np.linalg.eigvalsh(ekf.P).min() > -1e-9


def test_blocked_covariance_update_on_a_large_state():
    """Past one block of rows (256) the update still equals the dense textbook formula."""
    rng = np.random.default_rng(7)
    ekf = random_filter(rng, n_landmarks=300)
    sensor = RangeBearingSensor(0.2, 0.02)
    slots = np.array([0, 150, 299])
    z = sensor.observe(ekf.x, ekf.x[3:].reshape(-1, 2)[slots]) + rng.normal(0, 0.05, (3, 2))
    x_ref, P_ref, *_ = reference_update(ekf, sensor, slots, z)
    ekf.update(sensor, slots, z)
    np.testing.assert_allclose(ekf.x, x_ref, atol=1e-9)
    np.testing.assert_allclose(ekf.P, P_ref, atol=1e-9)
