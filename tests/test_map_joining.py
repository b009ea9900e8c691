"""EKF map joining (submap_slam/map_joining.py): exact on a linear-Gaussian toy, close to one EKF on a
simulated world, Jacobians against finite differences, bad pairings rejected."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.linalg import block_diag

from submap_slam.datasets import ToolboxWorldConfig, simulate
from submap_slam.ekf import EKFSlam
from submap_slam.estimators import EKFSlamEstimator, EstimatorSetup
from submap_slam.geometry import wrap_angle
from submap_slam.map_joining import StochasticMap, join_maps, transform_map, transform_map_jacobians
from submap_slam.models import CartesianSensor, MotionModel


class TranslationModel(MotionModel):
    """A robot that only translates: ``pose ← pose + [u·dt, 0]`` (heading fixed), noise ``σ² dt`` per axis."""

    control_dim = 2
    control_names = ("vx", "vy")

    def predict(self, pose, u, dt):
        return pose + np.array([u[0] * dt, u[1] * dt, 0.0])

    def jacobians(self, pose, u, dt):
        return np.eye(3), np.array([[dt, 0.0], [0.0, dt], [0.0, 0.0]])

    def noise_cov(self, u, dt):
        return 0.04 * np.eye(2)


def _linear_run(ekf: EKFSlam, rng_steps, sensor, motion) -> None:
    """Feed ``(u, z, ids)`` steps to ``ekf``: predict, update the known ids, augment the new ones."""
    for u, z, ids in rng_steps:
        ekf.predict(motion, u, 1.0, motion.noise_cov(u, 1.0))
        known = np.array([ekf.slot_of(i) is not None for i in ids], dtype=bool)
        if known.any():
            ekf.update(sensor, np.array([ekf.slot_of(i) for i in ids[known]]), z[known])
        ekf.augment(sensor, z[~known], ids[~known])


def _linear_steps(seed: int, n_steps: int):
    """A translating robot among 12 landmarks on a line, seeing those within 6 m (fixed seed)."""
    rng = np.random.default_rng(seed)
    landmarks = np.column_stack([np.arange(12) * 2.0, rng.uniform(-3, 3, 12)])
    pose = np.zeros(2)
    steps = []
    for _ in range(n_steps):
        u = np.array([1.0, 0.0])
        pose = pose + u + rng.normal(0, 0.2, 2)
        ids = np.flatnonzero(np.hypot(*(landmarks - pose).T) < 6.0)
        z = landmarks[ids] - pose + rng.normal(0, 0.1, (len(ids), 2))
        steps.append((u, z, ids))
    return steps


def _as_map(ekf: EKFSlam) -> StochasticMap:
    return StochasticMap(ekf.x.copy(), ekf.P.copy(), ekf.labels.copy())


def _pairs_by_label(a: StochasticMap, b: StochasticMap) -> np.ndarray:
    common, ia, ib = np.intersect1d(a.labels, b.labels, return_indices=True)
    return np.column_stack([ia, ib])


def _sorted(m: StochasticMap) -> tuple[np.ndarray, np.ndarray]:
    """Mean and covariance with the features in label order (robot first)."""
    order = np.argsort(m.labels)
    idx = np.concatenate([np.arange(3), (3 + 2 * order[:, None] + np.arange(2)).reshape(-1)])
    return m.x[idx], m.P[np.ix_(idx, idx)]


def test_linear_gaussian_join_equals_one_kalman_filter():
    """Heading 0 with zero variance: the composition is linear and joining is exact."""
    sensor, motion = CartesianSensor(0.1, 0.1, 6.0), TranslationModel()
    steps = _linear_steps(seed=4, n_steps=20)
    start_cov = np.diag([0.3, 0.2, 0.0])
    whole = EKFSlam(np.zeros(3), start_cov)
    _linear_run(whole, steps, sensor, motion)
    a = EKFSlam(np.zeros(3), start_cov)
    _linear_run(a, steps[:9], sensor, motion)
    b = EKFSlam(np.zeros(3), np.zeros((3, 3)))
    _linear_run(b, steps[9:], sensor, motion)
    A, B = _as_map(a), _as_map(b)
    pairs = _pairs_by_label(A, B)
    assert 3 <= len(pairs) < B.num_features  # shared features and new ones
    joined, d2 = join_maps(A, B, pairs)
    assert d2 > 0
    assert sorted(joined.labels.tolist()) == sorted(whole.labels.tolist())
    x, P = _sorted(joined)
    x_ref, P_ref = _sorted(_as_map(whole))
    np.testing.assert_allclose(x, x_ref, atol=1e-9)
    np.testing.assert_allclose(P, P_ref, atol=1e-9)


def test_a_kept_base_is_the_smoothed_pose_at_the_split():
    """Linear toy again, with B's base kept: it equals the robot at the split cloned into the
    one Kalman filter (a zero-noise copy of the robot's position, never observed again)."""
    sensor, motion = CartesianSensor(0.1, 0.1, 6.0), TranslationModel()
    steps = _linear_steps(seed=4, n_steps=20)
    start_cov = np.diag([0.3, 0.2, 0.0])
    whole = EKFSlam(np.zeros(3), start_cov)
    _linear_run(whole, steps[:9], sensor, motion)
    whole.augment(CartesianSensor(1e-12, 1e-12), np.zeros((1, 2)), np.array([999]))  # the clone
    _linear_run(whole, steps[9:], sensor, motion)
    a = EKFSlam(np.zeros(3), start_cov)
    _linear_run(a, steps[:9], sensor, motion)
    b = EKFSlam(np.zeros(3), np.zeros((3, 3)))
    _linear_run(b, steps[9:], sensor, motion)
    A, B = _as_map(a), _as_map(b)
    joined, _ = join_maps(A, B, _pairs_by_label(A, B), base_label=7)
    assert joined.pose_labels.tolist() == [7]
    poses, covs = joined.stored_poses()
    clone = whole.slot_of(999)
    np.testing.assert_allclose(poses[0, :2], whole.landmarks()[clone], atol=1e-9)
    np.testing.assert_allclose(covs[0, :2, :2], whole.landmark_covs(np.array([clone]))[0], atol=1e-9)
    assert poses[0, 2] == 0.0 and covs[0, 2, 2] == 0.0
    ref = _as_map(whole)
    mask = ref.labels != 999
    idx = np.concatenate([np.arange(3), (3 + 2 * np.flatnonzero(mask)[:, None] + np.arange(2)).reshape(-1)])
    x, P = _sorted(StochasticMap(joined.x[:-3], joined.P[:-3, :-3], joined.labels))
    x_ref, P_ref = _sorted(StochasticMap(ref.x[idx], ref.P[np.ix_(idx, idx)], ref.labels[mask]))
    np.testing.assert_allclose(x, x_ref, atol=1e-9)
    np.testing.assert_allclose(P, P_ref, atol=1e-9)


def test_join_statistic_is_the_mahalanobis_distance_of_the_pairs():
    """Two one-feature maps, uncorrelated robot: d² is Δᵀ(Σ_a + R Σ_b Rᵀ + J P_r Jᵀ)⁻¹Δ by hand."""
    a = StochasticMap(np.array([1.0, 2.0, 0.5, 3.0, 4.0]), np.diag([0.1, 0.2, 0.01, 0.3, 0.4]), np.array([7]))
    b = StochasticMap(np.array([0.5, 0.0, 0.1, 1.0, 2.5]), np.diag([0.0, 0.0, 0.0, 0.05, 0.02]), np.array([9]))
    joined, d2 = join_maps(a, b, [(0, 0)])
    c, s = np.cos(0.5), np.sin(0.5)
    R = np.array([[c, -s], [s, c]])
    q = np.array([1.0, 2.5])
    f_b = np.array([1.0, 2.0]) + R @ q
    J = np.array([[1.0, 0.0, -s * q[0] - c * q[1]], [0.0, 1.0, c * q[0] - s * q[1]]])
    S = np.diag([0.3, 0.4]) + R @ np.diag([0.05, 0.02]) @ R.T + J @ np.diag([0.1, 0.2, 0.01]) @ J.T
    delta = f_b - np.array([3.0, 4.0])
    assert d2 == pytest.approx(delta @ np.linalg.solve(S, delta), rel=1e-12)
    assert joined.labels.tolist() == [7]


def test_transform_jacobians_match_finite_differences():
    rng = np.random.default_rng(2)
    base = np.array([1.0, -2.0, 0.7])
    x_b = np.concatenate([[0.5, 0.3, -0.4], rng.normal(0, 5, 8), [2.0, -1.0, 2.5, -3.0, 1.0, -2.9]])  # 4 features, 2 poses
    J_base, rot = transform_map_jacobians(base, x_b, 4)
    J_local = block_diag(rot, 1.0, *[rot] * 4, rot, 1.0, rot, 1.0)

    def diff(f, x0, eps=1e-6):
        cols = []
        for i in range(len(x0)):
            e = np.zeros(len(x0))
            e[i] = eps
            d = f(x0 + e) - f(x0 - e)
            d[[2, 13, 16]] = wrap_angle(d[[2, 13, 16]])
            cols.append(d / (2 * eps))
        return np.column_stack(cols)

    np.testing.assert_allclose(J_base, diff(lambda p: transform_map(p, x_b, 4), base), atol=1e-7)
    np.testing.assert_allclose(J_local, diff(lambda x: transform_map(base, x, 4), x_b), atol=1e-7)


def test_bad_pairings_are_rejected_with_a_clear_error():
    a = StochasticMap(np.zeros(5), np.eye(5), np.array([1]))
    b = StochasticMap(np.zeros(7), np.eye(7), np.array([2, 1]))
    with pytest.raises(ValueError, match="slots"):
        join_maps(a, b, [(0, 2)])
    with pytest.raises(ValueError, match="two pairs"):
        join_maps(a, b, [(0, 0), (0, 1)])
    with pytest.raises(ValueError, match=r"labels \[1\]"):
        join_maps(a, b, [])
    with pytest.raises(ValueError, match="shape"):
        StochasticMap(np.zeros(4), np.eye(4), np.array([1]))


@pytest.fixture(scope="module")
def world():
    """The toolbox loop, observations every 0.2 s (fixed seed)."""
    return simulate(ToolboxWorldConfig(dt=0.1, observe_every=2), seed=5)


def _ekf_over(world, steps, origin: bool) -> EKFSlamEstimator:
    pose = np.zeros(3) if origin else world.initial_pose
    cov = np.zeros((3, 3)) if origin else world.initial_cov
    est = EKFSlamEstimator(EstimatorSetup(world.motion, world.sensor, pose, cov), {"association": {"mode": "known"}})
    for step in steps:
        est.process(step)
    return est


def test_joining_two_halves_of_a_simulated_run_is_close_to_one_ekf(world):
    """Nonlinear: the join is linearised once, the EKF at every step; they agree to a small
    fraction of the estimates' own standard deviations (measured at seed 5: 0.10 σ worst state
    number, σ within 4.4 %, d² = 12.7 for 22 dof)."""
    k = len(world.steps) // 2
    A = _as_map(_ekf_over(world, world.steps[:k], origin=False).ekf)
    B = _as_map(_ekf_over(world, world.steps[k:], origin=True).ekf)
    joined, d2 = join_maps(A, B, _pairs_by_label(A, B))
    whole = _as_map(_ekf_over(world, world.steps, origin=False).ekf)
    x, P = _sorted(joined)
    x_ref, P_ref = _sorted(whole)
    assert len(x) == len(x_ref)
    sigma = np.sqrt(np.diag(P_ref))
    err = np.abs(x - x_ref)
    err[2] = abs(wrap_angle(x[2] - x_ref[2]))
    assert np.max(err / sigma) < 0.2
    np.testing.assert_allclose(np.sqrt(np.diag(P)), sigma, rtol=0.1)  # σ within 10 %
    assert d2 < 3 * 2 * len(_pairs_by_label(A, B))  # the pairs are right: χ² near its dof
