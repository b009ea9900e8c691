"""FastSLAM 1.0 / 2.0 (``estimators/fastslam.py``) and its shared map storage (``particle_map.py``).

Expected values are computed here by hand (the motion model chained, a batch least-squares
landmark estimate, the new-landmark density's formula, the multinomial expectation of counts),
never by the code under test.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy import stats
from scipy.special import logsumexp

from submap_slam.datasets import simulate
from submap_slam.datasets.simulator import SensorConfig, WaypointWorldConfig
from submap_slam.estimators import EstimatorSetup, make_estimator
from submap_slam.estimators.fastslam import (  # registers the methods
    new_landmark_log_density,
    systematic_resample,
)
from submap_slam.geometry import rotation, wrap_angle
from submap_slam.models import CartesianSensor, RangeBearingSensor, UnicycleModel
from submap_slam.particle_map import ParticleMaps
from submap_slam.runner import run
from submap_slam.stream import Observations, Step

METHODS = ["fastslam1", "fastslam2"]
LANDMARKS = np.array([[5.0, 3.0], [12.0, -4.0], [20.0, 6.0], [8.0, 10.0]])


def _drive(sensor, n_steps: int, seed: int, noise: bool):
    """A noise-free unicycle drive on an arc past :data:`LANDMARKS`; the steps (observations
    with ids, noisy if ``noise``), the true poses ``(K + 1, 3)``."""
    rng = np.random.default_rng(seed)
    motion = UnicycleModel(sigma_v=0.0, sigma_omega=0.0)
    poses, steps = [np.zeros(3)], []
    for k in range(n_steps):
        u = np.array([1.0, 0.05 * math.sin(0.2 * k)])
        pose = motion.predict(poses[-1], u, 0.5)
        poses.append(pose)
        z = sensor.observe(pose, LANDMARKS)
        if noise:
            z = z + rng.standard_normal(z.shape) * np.sqrt(np.diag(sensor.R))
        obs = Observations(z[:, 0], z[:, 1], np.arange(len(LANDMARKS)))
        steps.append(Step(time=0.5 * (k + 1), dt=0.5, control=u, observations=obs))
    return motion, steps, np.array(poses)


@pytest.mark.parametrize("name", METHODS)
def test_one_particle_without_noise_follows_the_motion_model_exactly(name):
    sensor = RangeBearingSensor()
    motion, steps, truth = _drive(sensor, 30, seed=0, noise=False)
    setup = EstimatorSetup(motion, sensor, np.zeros(3), np.zeros((3, 3)))
    est = make_estimator(name, setup, {"particles": 1, "association": {"mode": "nn"}})
    for step in steps:
        est.process(step.without_ids())
    est.finalize()
    poses, covs = est.trajectory()
    np.testing.assert_allclose(poses[:, :2], truth[:, :2], atol=1e-9)
    np.testing.assert_allclose(wrap_angle(poses[:, 2] - truth[:, 2]), 0.0, atol=1e-9)
    np.testing.assert_allclose(covs, 0.0, atol=1e-12)  # one particle: no spread
    assert len(est.landmark_map()) == len(LANDMARKS)


@pytest.mark.parametrize("name", METHODS)
def test_known_association_on_a_linear_toy_equals_the_kalman_filter(name):
    """Exact poses and the Cartesian sensor: each landmark's EKF is the linear Kalman filter,
    whose estimate is the batch least-squares one ``Λ⁻¹ η`` with ``Λ = Σ Hᵀ R⁻¹ H``."""
    sensor = CartesianSensor(sigma_x=0.3, sigma_y=0.1, max_range=100.0)
    motion, steps, truth = _drive(sensor, 25, seed=1, noise=True)
    setup = EstimatorSetup(motion, sensor, np.zeros(3), np.zeros((3, 3)))
    est = make_estimator(name, setup, {"particles": 1, "association": {"mode": "known"}})
    for step in steps:
        est.process(step)
    est.finalize()
    m = est.landmark_map()
    R_inv = np.linalg.inv(sensor.R)
    for i in range(len(LANDMARKS)):
        info, eta = np.zeros((2, 2)), np.zeros(2)
        for k, step in enumerate(steps):
            pose = truth[k + 1]
            H = rotation(pose[2]).T
            z = np.array([step.observations.range[i], step.observations.bearing[i]])
            info += H.T @ R_inv @ H
            eta += H.T @ R_inv @ (z + H @ pose[:2])
        row = int(np.flatnonzero(m.labels == i)[0])
        np.testing.assert_allclose(m.xy[row], np.linalg.solve(info, eta), atol=1e-9)
        np.testing.assert_allclose(m.cov[row], np.linalg.inv(info), atol=1e-9)


def _small_world(seed: int = 2):
    """Eight landmarks ≥ 9 m apart around a rectangular lap, 0.5 s steps, noisy odometry."""
    config = WaypointWorldConfig(
        landmarks=((0, 8), (15, 9), (30, 7), (40, -3), (30, -14), (15, -13), (0, -12), (-9, -2)),
        route=((0, 0), (30, 0), (30, -6), (0, -6), (0, 0)),
        dt=0.5, speed=2.0, sigma_v=0.05, sigma_omega=math.radians(1.0),
        sensor=SensorConfig(max_range=15.0, sigma_range=0.1, sigma_bearing=math.radians(1.0)),
    )
    return simulate(config, seed=seed)


@pytest.mark.parametrize("name", METHODS)
def test_nn_association_finds_the_landmarks_of_a_small_world(name):
    world = _small_world()
    r = run(name, world, {"particles": 20, "association": {"mode": "nn"}})
    assert len(r.landmarks) == len(world.truth.landmarks)
    assert sorted(r.landmark_truth_ids.tolist()) == list(range(len(world.truth.landmarks)))
    used = r.observation_labels >= 0
    assert used.mean() > 0.95
    # one label per true landmark: the labels returned are those of the returned map's particle
    for lid in range(len(world.truth.landmarks)):
        assert len(np.unique(r.observation_labels[used & (r.observation_ids == lid)])) == 1


@pytest.mark.parametrize("name", METHODS)
def test_weights_stay_normalised(name):
    world = _small_world()
    est = make_estimator(name, EstimatorSetup.from_dataset(world),
                         {"particles": 15, "resample_threshold": 0.0, "association": {"mode": "nn"}})
    spread = []
    for step in world.steps[:40]:
        est.process(step.without_ids())
        assert abs(logsumexp(est.logw)) < 1e-9
        spread.append(est.logw.max() - est.logw.min())
    assert max(spread) > 1.0  # the weights did move: the check above is not of uniform weights


def test_the_same_seed_gives_the_same_run():
    world = _small_world()
    first, again, other = (run("fastslam1", world, {"particles": 10, "seed": s}) for s in (3, 3, 4))
    np.testing.assert_array_equal(first.poses, again.poses)
    np.testing.assert_array_equal(first.landmarks.xy, again.landmarks.xy)
    assert np.abs(first.poses - other.poses).max() > 1e-6


def test_new_landmark_density_by_hand():
    z = np.array([[4.0, 0.3], [12.0, -1.0]])
    rb = RangeBearingSensor(max_range=20.0, min_range=1.0, field_of_view=math.pi)
    area = 0.5 * math.pi * (20.0**2 - 1.0**2)
    np.testing.assert_allclose(new_landmark_log_density(rb, z), np.log(z[:, 0] / area))
    cart = CartesianSensor(max_range=10.0)
    np.testing.assert_allclose(new_landmark_log_density(cart, z), -math.log(math.pi * 100.0))


def test_systematic_resampling_keeps_the_distribution():
    """Counts over many resamplings match the weights (χ² against M·w per draw), and each draw
    gives every particle ⌊M wᵢ⌋ or ⌈M wᵢ⌉ copies (the low-variance property)."""
    rng = np.random.default_rng(7)
    M, runs = 40, 500
    w = rng.dirichlet(np.ones(M) * 0.7)
    totals = np.zeros(M)
    for _ in range(runs):
        counts = np.bincount(systematic_resample(w, rng.random()), minlength=M)
        assert counts.sum() == M
        assert np.all(counts >= np.floor(M * w) - 1e-9) and np.all(counts <= np.ceil(M * w) + 1e-9)
        totals += counts
    expected = runs * M * w
    big = expected >= 5
    chi2 = ((totals[big] - expected[big]) ** 2 / expected[big]).sum()
    assert stats.chi2.sf(chi2, big.sum() - 1) > 1e-3
    uniform = runs * np.ones(M)  # the test can fail: uniform counts are rejected
    chi2_uniform = ((uniform[big] - expected[big]) ** 2 / expected[big]).sum()
    assert stats.chi2.sf(chi2_uniform, big.sum() - 1) < 1e-6


def test_resampled_particles_share_blocks_and_copy_on_write():
    maps = ParticleMaps(3, block_size=4)
    for j in range(6):  # six landmarks in particle 0, two blocks
        maps.append(np.array([0]), np.array([[float(j), 0.0]]), np.eye(2)[None], np.array([j]))
    maps.resample(np.array([0, 0, 0]))
    assert maps.blocks_in_use == 2 and maps.block_copies == 0
    maps.set(np.array([1]), np.array([5]), mean=np.array([[50.0, 1.0]]))
    assert maps.block_copies == 1 and maps.blocks_in_use == 3
    np.testing.assert_array_equal(maps.get(np.arange(3), np.full(3, 5))["mean"][:, 0], [5.0, 50.0, 5.0])
    np.testing.assert_array_equal(maps.get(np.arange(3), np.full(3, 1))["mean"][:, 0], [1.0, 1.0, 1.0])
    maps.resample(np.array([1, 1, 2]))  # particle 0's own copy of block 1 is dropped and freed
    assert maps.blocks_in_use == 3
    np.testing.assert_array_equal(maps.get(np.arange(3), np.full(3, 5))["mean"][:, 0], [50.0, 50.0, 5.0])


def test_near_returns_every_landmark_within_the_radius():
    rng = np.random.default_rng(5)
    M, n = 4, 60
    maps = ParticleMaps(M, block_size=8)
    xy = np.cumsum(rng.normal(0, 3, (M, n, 2)), axis=1)  # landmarks along random walks
    for j in range(n):
        maps.append(np.arange(M), xy[:, j], np.broadcast_to(np.eye(2), (M, 2, 2)), np.full(M, j))
    centres = xy[:, 30] + 1.0
    slots, valid = maps.near(centres, 10.0)
    for i in range(M):
        inside = np.flatnonzero(np.linalg.norm(xy[i] - centres[i], axis=1) <= 10.0)
        got = set(slots[i, valid[i]].tolist())
        assert set(inside.tolist()) <= got
        assert len(got) < n  # the boxes did exclude something


@pytest.mark.parametrize("name", METHODS)
def test_nn_mode_reads_no_landmark_id(name):
    """The same steps with and without their ids give the same run in ``nn`` mode."""
    world = _small_world()
    runs = []
    for hide in (False, True):
        est = make_estimator(name, EstimatorSetup.from_dataset(world), {"particles": 8})
        labels = [est.process(s.without_ids() if hide else s) for s in world.steps[:60]]
        runs.append((np.concatenate(labels), est.current_pose()[0]))
    np.testing.assert_array_equal(runs[0][0], runs[1][0])
    np.testing.assert_array_equal(runs[0][1], runs[1][1])


def test_known_mode_leaves_clutter_unlabelled():
    sensor = RangeBearingSensor()
    motion, steps, _ = _drive(sensor, 5, seed=0, noise=False)
    obs = steps[0].observations
    steps[0] = Step(steps[0].time, steps[0].dt, steps[0].control,
                    Observations(obs.range, obs.bearing, np.array([0, -1, 2, 3])))
    est = make_estimator("fastslam1", EstimatorSetup(motion, sensor, np.zeros(3), np.zeros((3, 3))),
                         {"particles": 3, "association": {"mode": "known"}})
    np.testing.assert_array_equal(est.process(steps[0]), [0, -1, 2, 3])
    np.testing.assert_array_equal(est.process(steps[1]), [0, 1, 2, 3])
