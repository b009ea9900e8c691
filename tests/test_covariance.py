"""Joint marginal covariances from one pass over the Bayes tree, against gtsam.Marginals."""

import gtsam
import numpy as np
import pytest

from submap_slam.fusion.conversions import landmark_key, pose_key
from submap_slam.fusion.covariance import factor_joint_covariances


def _landmark_graph(seed: int, n_poses: int = 40, n_landmarks: int = 25):
    """A pose chain on a circle with range-bearing sightings of nearby landmarks (a loop)."""
    rng = np.random.default_rng(seed)
    angles = np.linspace(0, 2 * np.pi, n_poses, endpoint=False)
    poses = [gtsam.Pose2(10 * np.cos(a), 10 * np.sin(a), a + np.pi / 2) for a in angles]
    points = rng.uniform(-14, 14, (n_landmarks, 2))
    graph, values = gtsam.NonlinearFactorGraph(), gtsam.Values()
    graph.add(gtsam.PriorFactorPose2(pose_key(0), poses[0], gtsam.noiseModel.Diagonal.Sigmas([0.1, 0.1, 0.05])))
    odo = gtsam.noiseModel.Diagonal.Sigmas([0.05, 0.03, 0.02])
    obs = gtsam.noiseModel.Diagonal.Sigmas([0.02, 0.2])
    for k, pose in enumerate(poses):
        values.insert(pose_key(k), pose.compose(gtsam.Pose2(*rng.normal(0, 0.05, 3))))
        if k > 0:
            graph.add(gtsam.BetweenFactorPose2(pose_key(k - 1), pose_key(k), poses[k - 1].between(pose), odo))
    graph.add(gtsam.BetweenFactorPose2(pose_key(n_poses - 1), pose_key(0), poses[-1].between(poses[0]), odo))
    for j, p in enumerate(points):
        values.insert(landmark_key(j), p + rng.normal(0, 0.1, 2))
        seen = [k for k, pose in enumerate(poses) if np.hypot(*(pose.translation() - p)) < 9]
        for k in seen[:4] if len(seen) >= 2 else [0, n_poses // 2]:
            pose = poses[k]
            graph.add(gtsam.BearingRangeFactor2D(pose_key(k), landmark_key(j), pose.bearing(p), pose.range(p), obs))
    return graph, values


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_every_factor_joint_matches_gtsam_marginals(seed):
    graph, values = _landmark_graph(seed)
    key_sets = [list(graph.at(i).keys()) for i in range(graph.size())]
    covs = factor_joint_covariances(graph, values, key_sets)
    marginals = gtsam.Marginals(graph, values)
    for keys, cov in zip(key_sets, covs):
        expected = marginals.jointMarginalCovariance(gtsam.KeyVector(keys)).fullMatrix()
        np.testing.assert_allclose(cov, expected, rtol=1e-7, atol=1e-12)


def test_subset_of_a_factor_and_single_keys():
    graph, values = _landmark_graph(3)
    marginals = gtsam.Marginals(graph, values)
    keys = [landmark_key(4), pose_key(7), pose_key(0)]
    covs = factor_joint_covariances(graph, values, [[k] for k in keys])
    for key, cov in zip(keys, covs):
        np.testing.assert_allclose(cov, marginals.marginalCovariance(key), rtol=1e-7, atol=1e-12)


def test_a_set_outside_every_clique_is_refused():
    graph, values = _landmark_graph(0, n_poses=60)
    with pytest.raises(ValueError, match="no single clique"):
        factor_joint_covariances(graph, values, [[pose_key(5), pose_key(35)]])


def test_dense_and_bayes_tree_marginals_of_a_submap_problem_agree(monkeypatch):
    from submap_slam.fusion import smoothing

    graph, values = _landmark_graph(4)
    poses = [pose_key(k) for k in range(40)]
    landmarks = [key for key in values.keys() if key not in set(poses)][:3]
    dense = smoothing._marginal_covariances(graph, values, poses, landmarks)
    monkeypatch.setattr(smoothing, "DENSE_LIMIT", 0)
    tree = smoothing._marginal_covariances(graph, values, poses, landmarks)
    marginals = gtsam.Marginals(graph, values)
    for a, b in zip(dense, tree):
        np.testing.assert_allclose(a, b, rtol=1e-7, atol=1e-12)
    np.testing.assert_allclose(dense[0][17], marginals.marginalCovariance(pose_key(17)), rtol=1e-7, atol=1e-12)
    np.testing.assert_allclose(dense[1][2], marginals.marginalCovariance(landmarks[2]), rtol=1e-7, atol=1e-12)
