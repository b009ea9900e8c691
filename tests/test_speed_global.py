"""The speed changes of the global part keep its estimates: a submap problem (the refinement's
and the smoothing's, ``fusion/smoothing.py``) built from key arrays has the factors built one by
one with ``slam_factors`` (same order, keys, error and Hessian), for both sensor kinds; iSAM2
calls Python factors with the linearisation point held from Python (not a copy of it); the
final LM loop (run from Python) gives GTSAM's own iterations and solution, rejected steps included."""

import gtsam
import numpy as np
import pytest

from submap_slam.fusion.conversions import base_key, landmark_key, pose_key
from submap_slam.fusion.factors import submap_factor
from submap_slam.fusion.graph import IncrementalGraph, levenberg_marquardt
from submap_slam.fusion.slam_factors import CARTESIAN_GROUP_SIZE, detection_factors, odometry_factor
from submap_slam.fusion.smoothing import _submap_problem
from submap_slam.models import CartesianSensor, RangeBearingSensor


def _one_by_one(first_pose, steps, detections, sensor):
    """The factors of a submap problem, one call per step and per group of whole scans (the
    grouping rule of ``_submap_problem``'s docstring)."""
    graph = gtsam.NonlinearFactorGraph()
    for t, (delta, cov) in enumerate(steps):
        graph.add(odometry_factor(pose_key(first_pose + t), pose_key(first_pose + t + 1), delta, cov))
    limit = CARTESIAN_GROUP_SIZE if isinstance(sensor, CartesianSensor) else np.inf
    group = []
    for n, (t, z, gids) in enumerate(detections):
        group += [(pose_key(first_pose + t), landmark_key(int(g)), zi) for g, zi in zip(gids, z)]
        if group and (len(group) >= limit or n == len(detections) - 1):
            poses, lms, zs = zip(*group)
            for factor in detection_factors(sensor, poses, lms, np.array(zs)):
                graph.add(factor)
            group = []
    return graph


@pytest.mark.parametrize("sensor", [RangeBearingSensor(sigma_range=0.1, sigma_bearing=0.02),
                                    CartesianSensor(sigma_x=0.05, sigma_y=0.08)],
                         ids=["range-bearing", "cartesian"])
def test_a_submap_problem_from_key_arrays_has_the_factors_built_one_by_one(sensor):
    rng = np.random.default_rng(3)
    first_pose, k, m = 40, 12, 9
    steps = []
    for _ in range(k):
        A = rng.normal(size=(3, 3)) * 0.05
        steps.append((rng.normal(size=3) * [0.5, 0.05, 0.1], A @ A.T))
    detections = []
    for t in range(k + 1):
        n = int(rng.integers(0, 6))  # some scans see nothing
        gids = rng.choice(m, size=n, replace=False) + 100
        z = np.column_stack([rng.uniform(1, 10, n), rng.uniform(-1, 1, n)])
        detections.append((t, z, gids))
    poses = np.cumsum(rng.normal(size=(k + 1, 3)) * 0.3, axis=0)
    landmarks = {g: rng.normal(size=2) * 5 for g in range(100, 100 + m)}
    graph, values = _submap_problem(first_pose, poses, steps, detections, sensor, landmarks)
    reference = _one_by_one(first_pose, steps, detections, sensor)
    assert graph.size() == reference.size() > k
    for i in range(graph.size()):
        assert list(graph.at(i).keys()) == list(reference.at(i).keys())
    assert values.size() == k + 1 + m
    np.testing.assert_array_equal(np.array(values.atPose2(pose_key(first_pose + 5)).matrix()),
                                  gtsam.Pose2(*poses[5]).matrix())
    perturbed = gtsam.Values()
    for key in values.keys():
        if gtsam.Symbol(key).chr() == ord("x"):
            perturbed.insert(key, values.atPose2(key).retract(rng.normal(size=3) * 0.1))
        else:
            perturbed.insert(key, values.atPoint2(key) + rng.normal(size=2) * 0.1)
    assert graph.error(perturbed) == reference.error(perturbed) > 0
    ordering = gtsam.Ordering()
    for key in perturbed.keys():
        ordering.push_back(key)
    H, _ = graph.linearize(perturbed).hessian(ordering)
    H_ref, _ = reference.linearize(perturbed).hessian(ordering)
    np.testing.assert_array_equal(H, H_ref)


def _recording_factor(key, target, seen):
    """A Python factor ``x_key − target`` (a point) that records the ``Values`` object it is called with."""
    def error(this, values, jacobians):
        seen.append(values)
        if jacobians is not None:
            jacobians[0] = np.eye(2)
        return values.atPoint2(key) - target

    return gtsam.CustomFactor(gtsam.noiseModel.Isotropic.Sigma(2, 0.5), [key], error)


def test_isam2_calls_python_factors_with_its_held_linearization_point_not_a_copy():
    graph = IncrementalGraph("isam2")
    seen = []
    for g in range(5):
        graph.insert(landmark_key(g), np.array([g, 0.0]))
        graph.add(gtsam.PriorFactorPoint2(landmark_key(g), np.array([g, 0.0]), gtsam.noiseModel.Isotropic.Sigma(2, 1.0)))
    graph.add(_recording_factor(landmark_key(2), np.array([2.5, 1.0]), seen))
    graph.update()
    graph.add(_recording_factor(landmark_key(4), np.array([4.0, -1.0]), seen))
    graph.update()
    assert len(seen) >= 2
    assert all(values is graph._linearization_point for values in seen)
    assert graph.isam.getLinearizationPoint().size() == 5


def test_the_held_lm_loop_gives_gtsams_own_iterations_and_solution():
    rng = np.random.default_rng(5)
    graph = IncrementalGraph("isam2")
    graph.add(gtsam.PriorFactorPose2(base_key(0), gtsam.Pose2(), gtsam.noiseModel.Isotropic.Sigma(3, 1e-3)))
    graph.insert(base_key(0), gtsam.Pose2(0.3, -0.2, 0.4))
    for j in range(3):  # three submaps of four landmarks, each shared with the next, far from the truth
        graph.insert(base_key(j + 1), gtsam.Pose2(5.0 * (j + 1), 1.0, 0.8 * (j + 1)))
        ids = [2 * j + n for n in range(4)]
        for g in ids:
            if not graph.exists(landmark_key(g)):
                graph.insert(landmark_key(g), rng.normal(size=2) * 3)
        z = np.concatenate([[5.0, 0.0, 0.1], rng.normal(size=8) * 4])
        graph.add(submap_factor(base_key(j), base_key(j + 1), [landmark_key(g) for g in ids], z, np.eye(11) * 0.01))
    start = gtsam.Values(graph.estimate)
    stats = graph.optimize_batch()  # an iSAM2 step first, then LM from there
    params = gtsam.LevenbergMarquardtParams()
    params.setMaxIterations(100)
    params.setRelativeErrorTol(1e-6)
    isam = gtsam.ISAM2()
    isam.update(graph.graph, start)
    plain = gtsam.LevenbergMarquardtOptimizer(graph.graph, isam.calculateEstimate(), params)
    reference = plain.optimize()
    assert stats["iterations"] == plain.iterations() > 0
    assert stats["final_error"] == graph.graph.error(reference) < stats["initial_error"]
    for g in range(8):
        np.testing.assert_array_equal(graph.point(landmark_key(g)), reference.atPoint2(landmark_key(g)))


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_levenberg_marquardt_follows_gtsam_through_rejected_steps(seed):
    """A ring of poses seen by range and bearing, started with headings far off: GTSAM's LM
    rejects steps (raises λ) on the way; the Python loop takes the same ones, bit for bit."""
    rng = np.random.default_rng(seed)
    graph, values = gtsam.NonlinearFactorGraph(), gtsam.Values()
    graph.add(gtsam.PriorFactorPose2(pose_key(0), gtsam.Pose2(), gtsam.noiseModel.Isotropic.Sigma(3, 0.01)))
    odometry, sighting = gtsam.noiseModel.Diagonal.Sigmas([0.1, 0.1, 0.05]), gtsam.noiseModel.Diagonal.Sigmas([0.02, 0.1])
    landmarks = rng.uniform(-12, 12, size=(6, 2))
    for t in range(12):
        angle = 2 * np.pi * t / 12
        truth = gtsam.Pose2(8 * np.cos(angle), 8 * np.sin(angle), angle + np.pi / 2)
        values.insert(pose_key(t), gtsam.Pose2(truth.x() + rng.normal(), truth.y() + rng.normal(), truth.theta() + rng.normal() * 0.8))
        if t:
            graph.add(gtsam.BetweenFactorPose2(pose_key(t - 1), pose_key(t), gtsam.Pose2(2 * 8 * np.sin(np.pi / 12), 0, 2 * np.pi / 12), odometry))
        for g, xy in enumerate(landmarks):
            graph.add(gtsam.BearingRangeFactor2D(pose_key(t), landmark_key(g), truth.bearing(xy), truth.range(xy), sighting))
    for g, xy in enumerate(landmarks):
        values.insert(landmark_key(g), xy + rng.normal(size=2) * 2)
    params = gtsam.LevenbergMarquardtParams()
    params.setRelativeErrorTol(1e-6)
    optimizer = gtsam.LevenbergMarquardtOptimizer(graph, values, params)
    reference = optimizer.optimize()
    solution, iterations = levenberg_marquardt(graph, values, 100, 1e-6)
    assert optimizer.iterations() == iterations > 2
    rejected = round(np.log10(optimizer.lambda_() / params.getlambdaInitial())) + iterations  # λ ×10 each, ÷10 per step
    assert rejected > 0
    assert graph.error(solution) == graph.error(reference)
    for key in reference.keys():
        np.testing.assert_array_equal(_vector(solution, key), _vector(reference, key))


def _vector(values: gtsam.Values, key: int) -> np.ndarray:
    if gtsam.Symbol(key).chr() == ord("x"):
        pose = values.atPose2(key)
        return np.array([pose.x(), pose.y(), pose.theta()])
    return np.asarray(values.atPoint2(key))
