"""The incremental graph: iSAM2 and batch agree, and missing covariances are reported, not raised."""

import gtsam
import numpy as np

from submap_slam.fusion.conversions import base_key, gaussian, pose_cov_body_to_world, to_pose2
from submap_slam.fusion.graph import IncrementalGraph


def chain(graph: IncrementalGraph, n: int, with_prior: bool = True):
    if with_prior:
        graph.add(gtsam.PriorFactorPose2(base_key(0), gtsam.Pose2(), gtsam.noiseModel.Isotropic.Sigma(3, 1e-3)))
    graph.insert(base_key(0), gtsam.Pose2())
    for i in range(n):
        step = np.array([1.0, 0.0, 0.1])
        graph.add(gtsam.BetweenFactorPose2(base_key(i), base_key(i + 1), to_pose2(step), gaussian(np.eye(3) * 0.01)))
        graph.insert(base_key(i + 1), to_pose2(step * (i + 1.3)))
        graph.update()


def test_isam2_and_batch_reach_the_same_estimate():
    a, b = IncrementalGraph("isam2"), IncrementalGraph("lm")
    chain(a, 5)
    chain(b, 5)
    a.optimize_batch()
    for i in range(6):
        pa, pb = a.estimate.atPose2(base_key(i)), b.estimate.atPose2(base_key(i))
        assert pa.equals(pb, 1e-6)


def test_marginals_of_a_graph_without_gauge_are_reported_missing():
    graph = IncrementalGraph("lm")
    chain(graph, 3, with_prior=False)
    assert graph.joint_covariances([[base_key(0), base_key(1)]]) is None
    assert "ill-conditioned" in graph.warnings[0]


def test_world_covariance_rotates_the_body_frame_marginal():
    body = np.diag([4.0, 1.0, 0.5])
    world = pose_cov_body_to_world(np.pi / 2, body)
    np.testing.assert_allclose(world, np.diag([1.0, 4.0, 0.5]), atol=1e-12)


def test_a_failed_cholesky_update_is_redone_with_qr_and_reported():
    graph = IncrementalGraph("isam2")
    reference = IncrementalGraph("lm")
    chain(reference, 4)

    class FailingOnce:
        def __init__(self, isam):
            self.isam, self.failed = isam, False

        def update(self, *args):
            if not self.failed:
                self.failed = True
                raise RuntimeError("Indeterminate linear system detected while working near variable b2")
            return self.isam.update(*args)

        def __getattr__(self, name):
            return getattr(self.isam, name)

    graph.isam = FailingOnce(graph.isam)
    chain(graph, 4)
    assert "rebuilt with QR" in graph.warnings[0]
    graph.optimize_batch()
    reference.optimize_batch()
    for i in range(5):
        assert graph.estimate.atPose2(base_key(i)).equals(reference.estimate.atPose2(base_key(i)), 1e-5)


def test_single_variables_read_after_an_update_are_the_full_estimates():
    """After an iSAM2 update the estimate is read from iSAM2 only when asked: pose() and point()
    of one variable, and a variable added since, agree with the whole estimate read later."""
    from submap_slam.fusion.conversions import landmark_key

    graph = IncrementalGraph("isam2")
    chain(graph, 4)  # every step updated
    lm = landmark_key(0)
    graph.add(gtsam.BearingRangeFactor2D(base_key(4), lm, gtsam.Rot2.fromAngle(0.3), 2.0,
                                         gtsam.noiseModel.Isotropic.Sigma(2, 0.1)))
    graph.insert(lm, np.array([5.0, 1.0]))
    assert graph.exists(lm) and not graph.exists(landmark_key(1))
    np.testing.assert_array_equal(graph.point(lm), [5.0, 1.0])  # the guess, not yet solved
    graph.update()
    singles = [graph.pose(base_key(i)) for i in range(5)]
    point = graph.point(lm)
    graph.insert(base_key(5), gtsam.Pose2(9.0, 9.0, 0.0))  # after the update, before reading the estimate
    assert graph.pose(base_key(5)).equals(gtsam.Pose2(9.0, 9.0, 0.0), 0.0)
    whole = graph.estimate
    assert whole.size() == 7
    for i, pose in enumerate(singles):
        assert pose.equals(whole.atPose2(base_key(i)), 1e-12)
    np.testing.assert_allclose(point, whole.atPoint2(lm), atol=1e-12)
    assert not np.allclose(point, [5.0, 1.0])  # solved: it moved
    assert whole.atPose2(base_key(5)).equals(gtsam.Pose2(9.0, 9.0, 0.0), 0.0)


def test_after_releasing_isam2_each_update_is_one_gauss_newton_step():
    graph = IncrementalGraph("isam2")
    chain(graph, 4)
    before = graph.isam.calculateEstimate()
    graph.release_incremental()
    assert graph.isam is None and graph.solver == "gauss_newton"
    for i in range(5):
        assert graph.pose(base_key(i)).equals(before.atPose2(base_key(i)), 0.0)
    # a loop closure pulling the last pose back, far from the chained guess: one linearised step
    graph.add(gtsam.BetweenFactorPose2(base_key(0), base_key(4), gtsam.Pose2(2.0, 1.0, 0.5), gaussian(np.eye(3) * 0.01)))
    start = gtsam.Values(graph.estimate)
    linear = graph.graph.linearize(start)
    expected = start.retract(linear.optimize(gtsam.Ordering.ColamdGaussianFactorGraph(linear)))
    graph.update()
    for i in range(5):
        assert graph.pose(base_key(i)).equals(expected.atPose2(base_key(i)), 0.0)
    assert graph.graph.error(graph.estimate) > 1e-3  # one step, not converged (the final LM polishes)
