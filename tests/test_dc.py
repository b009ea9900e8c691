"""Divide and Conquer SLAM (submap_slam/estimators/dc.py): the tree and sequential schedules agree
exactly on a linear toy, known-mode accuracy and consistency beside the plain EKF, map-to-map
association without ids finds the id pairings."""

from __future__ import annotations

import numpy as np
import pytest

from submap_slam.datasets import ToolboxWorldConfig, simulate
from submap_slam.ekf import EKFSlam
from submap_slam.estimators import DCConfig, DCEstimator, EKFSlamEstimator, EstimatorSetup
from submap_slam.estimators.dc import match_features
from submap_slam.evaluation import evaluate, metrics
from submap_slam.map_joining import StochasticMap
from submap_slam.models import CartesianSensor, MotionModel
from submap_slam.runner import run
from submap_slam.stream import Observations, Step

KNOWN = {"association": {"mode": "known"}}


class TranslationModel(MotionModel):
    """A robot that only translates: ``pose ← pose + [u·dt, 0]`` (heading fixed), noise ``0.04 I`` per step."""

    control_dim = 2
    control_names = ("vx", "vy")

    def predict(self, pose, u, dt):
        return pose + np.array([u[0] * dt, u[1] * dt, 0.0])

    def jacobians(self, pose, u, dt):
        return np.eye(3), np.array([[dt, 0.0], [0.0, dt], [0.0, 0.0]])

    def noise_cov(self, u, dt):
        return 0.04 * np.eye(2)


def _linear_steps(seed: int, n_steps: int) -> list[Step]:
    """A translating robot among 16 landmarks, seeing those within 6 m as points in its frame
    (``x`` in the range column, ``y`` in the bearing column, as :class:`CartesianSensor` reads them)."""
    rng = np.random.default_rng(seed)
    landmarks = np.column_stack([np.arange(16) * 1.5, rng.uniform(-3, 3, 16)])
    pose, steps = np.zeros(2), []
    for k in range(n_steps):
        pose = pose + np.array([1.0, 0.0]) + rng.normal(0, 0.2, 2)
        ids = np.flatnonzero(np.hypot(*(landmarks - pose).T) < 6.0)
        z = landmarks[ids] - pose + rng.normal(0, 0.1, (len(ids), 2))
        steps.append(Step(float(k + 1), 1.0, np.array([1.0, 0.0]), Observations(z[:, 0], z[:, 1], ids)))
    return steps


def _final_map(est) -> tuple[np.ndarray, np.ndarray]:
    """Mean and covariance of ``[robot; features in label order]``."""
    m = est.global_map() if isinstance(est, DCEstimator) else StochasticMap(est.ekf.x, est.ekf.P, est.ekf.labels)
    order = np.argsort(m.labels)
    idx = np.concatenate([np.arange(3), (3 + 2 * order[:, None] + np.arange(2)).reshape(-1)])
    return m.x[idx], m.P[np.ix_(idx, idx)]


def test_tree_and_sequential_give_the_kalman_filter_on_a_linear_toy():
    """Heading 0 with zero variance: every join is exact, so the order of the joins does not
    matter and both schedules give the one Kalman filter over the run (to 1e-9)."""
    setup = EstimatorSetup(TranslationModel(), CartesianSensor(0.1, 0.1, 6.0), np.zeros(3), np.diag([0.2, 0.1, 0.0]))
    steps = _linear_steps(seed=3, n_steps=26)
    estimators = {}
    for schedule in ("tree", "sequential"):
        est = DCEstimator(setup, {"local": KNOWN, "schedule": schedule, "closing": {"max_steps": 3}})
        for step in steps:
            est.process(step)
        est.finalize()
        estimators[schedule] = est
    ekf = EKFSlamEstimator(setup, KNOWN)
    for step in steps:
        ekf.process(step)
    tree, seq = estimators["tree"], estimators["sequential"]
    assert tree.diagnostics()["local_maps"] == seq.diagnostics()["local_maps"] == 9
    # the tree joins small maps first (4 + 2 + 1 joins of equals, then the leftovers); sequential grows one map
    assert tree.diagnostics()["join_features"].tolist() != seq.diagnostics()["join_features"].tolist()
    x_ref, P_ref = _final_map(ekf)
    for est in (tree, seq):
        x, P = _final_map(est)
        np.testing.assert_allclose(x, x_ref, atol=1e-9)
        np.testing.assert_allclose(P, P_ref, atol=1e-9)
        pose, cov = est.current_pose()
        np.testing.assert_allclose(pose, ekf.ekf.pose, atol=1e-9)
        np.testing.assert_allclose(cov, ekf.ekf.pose_cov, atol=1e-9)
    # the bases of the local maps are exact in both, so the paths put on them agree too
    for a, b in zip(tree.trajectory(), seq.trajectory()):
        assert a.shape[0] == len(steps) + 1
        np.testing.assert_allclose(a, b, atol=1e-9)
    # and differ from the filtered path: a base is smoothed by the data after it
    assert np.abs(tree.trajectory()[0][5:] - ekf.trajectory()[0][5:]).max() > 1e-3


SEEDS = (0, 1, 2)


@pytest.fixture(scope="module")
def monte_carlo():
    """Plain EKF and dc (tree) with known ids on the toolbox loop (observations every 0.2 s), 3 seeds."""
    out = {"ekf": [], "dc": []}
    for seed in SEEDS:
        world = simulate(ToolboxWorldConfig(dt=0.1, observe_every=2), seed=seed)
        for name, config in (("ekf", KNOWN), ("dc", {"local": KNOWN})):
            r = run(name, world, config)
            out[name].append((evaluate(r, world), metrics.pose_nees(r.poses, r.pose_covs, world.truth.poses)))
    return out


def test_known_mode_accuracy_is_within_a_factor_of_the_ekf(monte_carlo):
    """The map is the joined one, the path each local path on its base in it (measured over
    these 3 seeds: mean ATE 0.97x the EKF's filtered path, mean landmark RMSE 0.26x: the paper's claim, more precise than one EKF over the run)."""
    ate = {name: np.mean([e["ate"] for e, _ in runs]) for name, runs in monte_carlo.items()}
    lm = {name: np.mean([e["landmark_rmse"] for e, _ in runs]) for name, runs in monte_carlo.items()}
    assert ate["dc"] < 1.5 * ate["ekf"]
    assert lm["dc"] < lm["ekf"]
    assert all(e["landmarks"] == e["landmarks_matched"] for e, _ in monte_carlo["dc"])


def test_known_mode_pose_anees_lies_in_the_chi2_band(monte_carlo):
    nees = np.array([n for _, n in monte_carlo["dc"]])
    anees = metrics.anees(nees)
    lo, hi = metrics.anees_bounds(len(SEEDS), 3)
    assert lo < np.nanmean(anees) < hi
    assert np.nanmean(((anees > lo) & (anees < hi))[1:]) > 0.85  # steps are correlated: some slack


def _half_maps(world) -> tuple[StochasticMap, StochasticMap]:
    """Known-id EKF maps of the two halves of ``world``'s run, the second from the first's end."""
    half = len(world.steps) // 2
    maps = []
    for steps, pose, cov in ((world.steps[:half], world.initial_pose, world.initial_cov),
                             (world.steps[half:], np.zeros(3), np.zeros((3, 3)))):
        est = EKFSlamEstimator(EstimatorSetup(world.motion, world.sensor, pose, cov), KNOWN)
        for step in steps:
            est.process(step)
        maps.append(StochasticMap(est.ekf.x.copy(), est.ekf.P.copy(), est.ekf.labels.copy()))
    return maps[0], maps[1]


@pytest.fixture(scope="module")
def half_maps():
    return _half_maps(simulate(ToolboxWorldConfig(dt=0.1, observe_every=2), seed=4))


@pytest.mark.parametrize("matcher", ["jcbb", "ccda"])
def test_matching_two_maps_without_ids_finds_the_id_pairings(matcher, half_maps):
    a, b = half_maps
    _, ia, ib = np.intersect1d(a.labels, b.labels, return_indices=True)
    assert len(ia) >= 5
    found = match_features(a, b, DCConfig(matcher=matcher))
    assert sorted(map(tuple, found.tolist())) == sorted(zip(ia.tolist(), ib.tolist()))


def test_unknown_association_run_maps_every_landmark_once(monte_carlo):
    world = simulate(ToolboxWorldConfig(dt=0.1, observe_every=2), seed=SEEDS[-1])
    e = evaluate(run("dc", world, {"local": {"association": {"mode": "nn"}}}), world)
    known = monte_carlo["dc"][-1][0]
    assert e["landmarks_matched"] == known["landmarks"]
    assert e["landmarks"] <= 1.1 * known["landmarks"]
    assert e["ate"] < 1.5 * known["ate"] + 0.05


def test_kept_bases_do_not_change_the_map_or_the_joins():
    """Stored poses are extra state rows that no constraint touches: with or without them, on a
    nonlinear run (toolbox world, heading uncertain), the final map (means and covariances) and
    every join's χ² are the same (to 1e-9): the bases' bookkeeping cannot move the features."""
    world = simulate(ToolboxWorldConfig(dt=0.1, observe_every=2), seed=4)
    maps, joins = {}, {}
    for keep in (True, False):
        est = DCEstimator(EstimatorSetup.from_dataset(world), {"local": KNOWN, "keep_bases": keep,
                                                               "closing": {"max_steps": 40}})
        for step in world.steps[:600]:
            est.process(step)
        est.finalize()
        d = est.diagnostics()
        maps[keep], joins[keep] = est.global_map(), (d["join_pairs"], d["join_chi2"])
    with_bases, without = maps[True], maps[False]
    assert with_bases.num_poses == d["local_maps"] - 1 > 10 and without.num_poses == 0
    n = 3 + 2 * without.num_features
    np.testing.assert_array_equal(with_bases.labels, without.labels)
    np.testing.assert_allclose(with_bases.x[:n], without.x, atol=1e-9)
    np.testing.assert_allclose(with_bases.P[:n, :n], without.P, atol=1e-9)
    np.testing.assert_array_equal(joins[True][0], joins[False][0])
    assert (joins[True][0] > 0).sum() > 5
    np.testing.assert_array_equal(joins[True][1] == 0, joins[True][0] == 0)  # χ² 0 exactly where nothing is matched
    np.testing.assert_allclose(joins[True][1], joins[False][1], rtol=1e-9, atol=1e-9)
