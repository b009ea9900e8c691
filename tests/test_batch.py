"""The batch maximum-likelihood reference solver (method ``"batch"``).

Known optima (a hand-solved linear case, noise-free data), stationarity and agreement with a graph
built directly with gtsam, accuracy against the EKF, χ² consistency of the Marginals covariances
(which checks the body → world conversion), the conversion on analytic cases, bad input.
"""

import ast
import math
import subprocess
import sys
from pathlib import Path

import gtsam
import numpy as np
import pytest
from pydantic import ValidationError

from submap_slam.datasets import load_dataset
from submap_slam.estimators import EstimatorSetup, make_estimator
from submap_slam.estimators import batch as estimators_batch
from submap_slam.estimators import isam2 as estimators_isam2
from submap_slam.estimators.batch import BatchEstimator
from submap_slam.evaluation import evaluate, metrics
from submap_slam.fusion import batch as batch_module
from submap_slam.fusion.batch import FullSlamProblem
from submap_slam.fusion.conversions import pose_cov_body_to_world, pose_cov_world_to_body
from submap_slam.fusion.conversions import REGULARISATION, gaussian, landmark_key, pose_key, to_pose2
from submap_slam.models import CarModel, CartesianSensor, OdometryModel, RangeBearingSensor
from submap_slam.runner import run
from submap_slam.stream import UNKNOWN_ID, Observations, Step

ANCHOR = 1e-6  # the default anchor_sigma


def _setup(motion, sensor, pose0=(0.0, 0.0, 0.0), cov0=None):
    return EstimatorSetup(motion, sensor, np.array(pose0, dtype=float), np.zeros((3, 3)) if cov0 is None else cov0)


def _obs(z, ids):
    z = np.asarray(z, dtype=float).reshape(-1, 2)
    return Observations(z[:, 0].copy(), z[:, 1].copy(), np.asarray(ids, dtype=np.int64))


def _solve(setup, steps, config=None):
    est = BatchEstimator(setup, config)
    labels = [est.process(s) for s in steps]
    est.finalize()
    return est, labels


@pytest.fixture(scope="module")
def toolbox0():
    return load_dataset("sim:toolbox", 0)


@pytest.fixture(scope="module")
def toolbox0_batch(toolbox0):
    est = BatchEstimator(EstimatorSetup.from_dataset(toolbox0), {"initialisation": "odometry"})
    for step in toolbox0.steps:
        est.process(step)
    est.finalize()
    return est


# --------------------------------------------------------------------------- known optima


@pytest.mark.parametrize("sensor", [RangeBearingSensor(0.2, 0.01, max_range=100), CartesianSensor(0.2, 0.1, max_range=100)])
def test_one_dimensional_corridor_equals_the_hand_solved_linear_least_squares(sensor):
    """Robot and landmarks on the x axis, controls [dx, 0, 0], detections straight ahead.

    The problem is symmetric under y → −y, θ → −θ, so the optimum has y = θ = 0 and the bearing
    (or lateral) residuals vanish; what remains is linear in the x's: a prior x0 = 0, odometry
    x_{k+1} − x_k = u_k and ranges l_j − x_k = r. Its weighted least squares is the optimum.
    """
    rng = np.random.default_rng(3)
    sx = 0.3
    motion = OdometryModel(default_cov=np.diag([sx**2, 0.1**2, 0.05**2]))
    K, landmarks = 6, np.array([14.0, 17.0, 25.0])
    true_x = np.arange(K + 1) * 2.0
    u = np.diff(true_x) + rng.normal(0, sx, K)
    s_r = math.sqrt(sensor.R[0, 0])
    steps, rows, rhs, w = [], [], [], []
    n = K + 1 + len(landmarks)
    for k in range(K):
        seen = [j for j in range(3) if (k + j) % 2 == 0]
        r = landmarks[seen] - true_x[k + 1] + rng.normal(0, s_r, len(seen))
        steps.append(Step(float(k + 1), 1.0, np.array([u[k], 0.0, 0.0]), _obs(np.column_stack([r, np.zeros(len(r))]), seen)))
        row = np.zeros(n); row[k + 1], row[k] = 1.0, -1.0
        rows.append(row); rhs.append(u[k]); w.append(1.0 / (sx**2 + REGULARISATION))
        for j, rj in zip(seen, r):
            row = np.zeros(n); row[K + 1 + j], row[k + 1] = 1.0, -1.0
            rows.append(row); rhs.append(rj); w.append(1.0 / s_r**2)
    row = np.zeros(n); row[0] = 1.0
    rows.append(row); rhs.append(0.0); w.append(1.0 / ANCHOR**2)
    A, b, sw = np.array(rows), np.array(rhs), np.sqrt(np.array(w))
    x_hat = np.linalg.lstsq(A * sw[:, None], b * sw, rcond=None)[0]
    half_chi2 = 0.5 * np.sum((sw * (A @ x_hat - b)) ** 2)

    est, _ = _solve(_setup(motion, sensor), steps)
    poses, _ = est.trajectory()
    lm = est.landmark_map()
    np.testing.assert_allclose(poses[:, 0], x_hat[: K + 1], atol=1e-9)
    np.testing.assert_allclose(poses[:, 1:], 0.0, atol=1e-9)
    np.testing.assert_array_equal(lm.labels, [0, 1, 2])
    np.testing.assert_allclose(lm.xy[:, 0], x_hat[K + 1 :], atol=1e-9)
    np.testing.assert_allclose(lm.xy[:, 1], 0.0, atol=1e-9)
    d = est.diagnostics()
    assert d["final_error"] == pytest.approx(half_chi2, rel=1e-9)
    assert d["odometry_error"] > 2 * d["final_error"]  # dead reckoning was not the optimum


@pytest.mark.parametrize("sensor", [RangeBearingSensor(0.1, 0.01, max_range=100), CartesianSensor(0.1, 0.1, max_range=100)])
@pytest.mark.parametrize("initialisation", ["odometry", "isam2"])
def test_noise_free_data_give_the_truth_with_zero_error(sensor, initialisation):
    motion = CarModel(wheelbase=2.0)
    rng = np.random.default_rng(1)
    landmarks = rng.uniform(-15, 15, (8, 2))
    pose = np.array([1.0, -2.0, 0.4])
    truth, steps = [pose], []
    for k in range(60):
        u = np.array([3.0, 0.3 * math.sin(0.1 * k)])
        pose = motion.predict(pose, u, 0.2)
        truth.append(pose)
        seen = np.flatnonzero(rng.random(8) < 0.4)
        steps.append(Step(0.2 * (k + 1), 0.2, u, _obs(sensor.observe(pose, landmarks[seen]), seen)))
    est, _ = _solve(_setup(motion, sensor, truth[0]), steps, {"initialisation": initialisation})
    poses, covs = est.trajectory()
    np.testing.assert_allclose(poses, np.array(truth), atol=1e-8)
    lm = est.landmark_map()
    np.testing.assert_allclose(lm.xy, landmarks[lm.labels], atol=1e-8)
    assert est.diagnostics()["final_error"] < 1e-12
    assert np.all(np.isfinite(covs)) and np.all(np.isfinite(lm.cov))


def test_cartesian_grouping_does_not_change_the_solution():
    rng = np.random.default_rng(8)
    motion, sensor = OdometryModel(), CartesianSensor(0.2, 0.1, max_range=100)
    landmarks = rng.uniform(-10, 10, (6, 2))
    pose, steps = np.zeros(3), []
    for k in range(40):
        u = np.array([0.5, 0.0, 0.15]) + rng.normal(0, 0.05, 3)
        pose = motion.predict(pose, u, 1.0)
        seen = np.flatnonzero(rng.random(6) < 0.3)
        z = sensor.observe(pose, landmarks[seen]) + rng.normal(0, 0.15, (len(seen), 2))
        steps.append(Step(float(k + 1), 1.0, u, _obs(z, seen)))
    results = []
    for size in (1, 5, 1000):
        est, _ = _solve(_setup(motion, sensor), steps, {"cartesian_model": "python", "cartesian_factor_size": size,
                                                         "initialisation": "isam2"})
        graph = est.problem.graph
        n_custom = sum(isinstance(graph.at(i), gtsam.CustomFactor) for i in range(graph.size()))
        results.append((est.trajectory(), est.diagnostics()["final_error"], n_custom))
    (poses1, covs1), err1, n1 = results[0]
    assert n1 > results[1][2] > results[2][2] == 1
    for (poses, covs), err, _ in results[1:]:
        assert err == pytest.approx(err1, rel=1e-9)
        np.testing.assert_allclose(poses, poses1, atol=1e-8)
        np.testing.assert_allclose(covs, covs1, rtol=1e-6, atol=1e-12)


# --------------------------------------------------------------------------- the ML solution


def _independent_graph(dataset):
    """The same problem written directly with gtsam, from the dataset (the project's step noise
    convention: ``relative_motion`` regularised by ``conversions.gaussian``)."""
    graph = gtsam.NonlinearFactorGraph()
    graph.add(gtsam.PriorFactorPose2(pose_key(0), to_pose2(dataset.initial_pose), gtsam.noiseModel.Isotropic.Sigma(3, ANCHOR)))
    s = dataset.sensor
    noise = gtsam.noiseModel.Diagonal.Sigmas(np.array([s.sigma_bearing, s.sigma_range]))
    for k, step in enumerate(dataset.steps):
        delta, cov = dataset.motion.relative_motion(step.control, step.dt, dataset.motion.noise_cov(step.control, step.dt))
        graph.add(gtsam.BetweenFactorPose2(pose_key(k), pose_key(k + 1), to_pose2(delta), gaussian(cov)))
        obs = step.observations
        for r, b, i in zip(obs.range, obs.bearing, obs.landmark_id):
            graph.add(gtsam.BearingRangeFactor2D(pose_key(k + 1), landmark_key(int(i)), gtsam.Rot2(b), r, noise))
    return graph


def _lm(graph, values):
    params = gtsam.LevenbergMarquardtParams()
    params.setRelativeErrorTol(1e-12)
    params.setAbsoluteErrorTol(0.0)
    params.setMaxIterations(200)
    return gtsam.LevenbergMarquardtOptimizer(graph, values, params).optimize()


def test_solution_is_a_stationary_point_and_matches_an_independent_gtsam_construction(toolbox0, toolbox0_batch):
    est, truth = toolbox0_batch, toolbox0.truth
    d = est.diagnostics()
    assert d["final_error"] < 0.1 * d["initial_error"]
    assert d["factors"] == 1 + len(toolbox0.steps) + toolbox0.num_observations
    seen = np.unique(np.concatenate([s.observations.landmark_id for s in toolbox0.steps]))
    assert d["poses"] == len(toolbox0.steps) + 1 and d["landmarks"] == len(seen)
    # re-optimising from the solution does not lower the error
    again = _lm(est.problem.graph, est.problem.solution)
    assert est.problem.graph.error(again) > d["final_error"] * (1 - 1e-6)
    # an independent graph, started from the truth, reaches the same optimum
    graph = _independent_graph(toolbox0)
    start = gtsam.Values()
    for k, pose in enumerate(truth.poses):
        start.insert(pose_key(k), to_pose2(pose))
    for i in est.landmark_map().labels:
        start.insert(landmark_key(int(i)), truth.landmarks[i])
    reference = _lm(graph, start)
    assert graph.error(reference) == pytest.approx(d["final_error"], rel=1e-6)
    assert graph.error(est.problem.solution) == pytest.approx(d["final_error"], rel=1e-9)  # same objective
    poses, _ = est.trajectory()
    np.testing.assert_allclose(poses[:, :2], gtsam.utilities.extractPose2(reference)[:, :2], atol=1e-6)
    np.testing.assert_allclose(est.landmark_map().xy, gtsam.utilities.extractPoint2(reference), atol=1e-6)


def test_every_initialisation_and_optimizer_reaches_the_same_optimum(toolbox0, toolbox0_batch):
    reference = toolbox0_batch.diagnostics()["final_error"]
    poses_ref, _ = toolbox0_batch.trajectory()
    for config in ({"initialisation": "isam2"}, {"initialisation": "odometry", "optimizer": "dogleg"}):
        result = run("batch", toolbox0, {**config, "covariances": False})
        assert result.diagnostics["initialisation_used"] == config["initialisation"]
        assert result.diagnostics["final_error"] == pytest.approx(reference, rel=1e-8)
        np.testing.assert_allclose(result.poses[:, :2], poses_ref[:, :2], atol=1e-5)
        assert np.all(np.isnan(result.pose_covs))


RUNS = 10


@pytest.fixture(scope="module")
def monte_carlo():
    """Batch solutions (odometry start, Marginals covariances) of 10 seeded toolbox worlds."""
    runs = []
    for seed in range(RUNS):
        dataset = load_dataset("sim:toolbox", seed)
        runs.append((dataset, run("batch", dataset, {"initialisation": "odometry"})))
    return runs


def test_batch_is_more_accurate_than_the_ekf_and_far_better_than_odometry(monte_carlo):
    for dataset, result in monte_carlo[:3]:
        batch = evaluate(result, dataset)
        ekf = evaluate(run("ekf", dataset, {"association": {"mode": "known"}}), dataset)
        odometry = evaluate(run("odometry", dataset), dataset)
        assert batch["ate"] <= ekf["ate"]
        assert batch["landmark_rmse"] <= ekf["landmark_rmse"]
        assert batch["ate"] < 0.1 * odometry["ate"]


# --------------------------------------------------------------------------- consistency


def test_pose_and_landmark_anees_lie_in_the_chi2_band(monte_carlo):
    """ANEES over 10 independent runs, per pose (and per landmark).

    The NEES of one smoothed trajectory is strongly correlated from pose to pose, so pooling
    every pose of every run as independent would give a band far too narrow. Across runs the
    errors are independent, so at each pose ``RUNS · ANEES ~ χ²(3 · RUNS)``: the test is exact per
    pose, and a consistent solver has about 95 % of its poses inside the band, and a time-average
    near 3. An error in the body → world conversion of the Marginals (the heading rotates the
    position block) breaks both.
    """
    pose_nees, landmark_nees = [], []
    for dataset, result in monte_carlo:
        pose_nees.append(metrics.pose_nees(result.poses, result.pose_covs, dataset.truth.poses))
        lm = result.landmarks
        landmark_nees.append(metrics.nees(lm.xy - dataset.truth.landmarks[lm.labels], lm.cov))
    anees = metrics.anees(np.array(pose_nees))[1:]  # pose 0 is the anchor
    lo, hi = metrics.anees_bounds(RUNS, 3)
    assert lo < np.mean(anees) < hi
    assert np.mean((anees > lo) & (anees < hi)) > 0.85
    lm_anees = metrics.anees(np.array(landmark_nees))
    lo, hi = metrics.anees_bounds(RUNS, 2)
    assert lo < np.mean(lm_anees) < hi
    assert np.mean((lm_anees > lo) & (lm_anees < hi)) > 0.8


def test_single_step_world_covariance_equals_propagated_control_noise():
    """From an anchored pose with heading 0.7 rad, one car step: Σ_world(x1) = V Q Vᵀ (plus the
    tiny anchor and the 1e-7 regularisation, which the orthogonal conversion leaves isotropic)."""
    motion = CarModel(wheelbase=2.5, sigma_v=0.4, sigma_steer=0.1)
    pose0 = np.array([3.0, -1.0, 0.7])
    u, dt = np.array([2.0, 0.25]), 1.0
    est, _ = _solve(_setup(motion, RangeBearingSensor(), pose0), [Step(1.0, dt, u)])
    poses, covs = est.trajectory()
    G, V = motion.jacobians(pose0, u, dt)
    expected = V @ motion.noise_cov(u, dt) @ V.T + REGULARISATION * np.eye(3)
    np.testing.assert_allclose(poses[1], motion.predict(pose0, u, dt), atol=1e-12)
    np.testing.assert_allclose(covs[1], expected, atol=1e-9)
    np.testing.assert_allclose(covs[0], ANCHOR**2 * np.eye(3), atol=1e-15)
    # the body-frame marginal is different (rotated): the conversion is not a no-op here
    body = pose_cov_world_to_body(poses[1, 2], covs[1])
    assert np.abs(body - covs[1]).max() > 1e-3
    np.testing.assert_allclose(pose_cov_body_to_world(poses[1, 2], body), covs[1], atol=1e-15)


def test_odometry_chain_covariances_equal_dead_reckoning_propagation():
    """Without landmarks the optimum is dead reckoning and its marginals are G P Gᵀ + V Q Vᵀ
    propagated step by step, including a non-zero, correlated, initial covariance."""
    Q = np.array([[0.04, 0.01, 0.0], [0.01, 0.02, 0.003], [0.0, 0.003, 0.01]])
    motion = OdometryModel(default_cov=Q)
    cov0 = np.array([[0.5, 0.1, 0.02], [0.1, 0.3, -0.01], [0.02, -0.01, 0.05]])
    setup = _setup(motion, RangeBearingSensor(), (2.0, 1.0, -2.5), cov0)
    rng = np.random.default_rng(0)
    steps = [Step(float(k + 1), 1.0, np.array([1.0, 0.2, 0.3]) + rng.normal(0, 0.1, 3)) for k in range(15)]
    est, _ = _solve(setup, steps)
    odo = make_estimator("odometry", setup)
    for s in steps:
        odo.process(s)
    poses, covs = est.trajectory()
    ref_poses, ref_covs = odo.trajectory()
    np.testing.assert_allclose(poses, ref_poses, atol=1e-9)
    np.testing.assert_allclose(covs, ref_covs, rtol=1e-4, atol=1e-5)


# --------------------------------------------------------------------------- input and failures


def test_unknown_ids_are_dropped_and_invalid_detections_rejected():
    sensor = RangeBearingSensor()
    est = BatchEstimator(_setup(OdometryModel(), sensor))
    z = [[5.0, 0.1], [np.nan, 0.2], [4.0, -0.3], [-1.0, 0.0], [6.0, np.inf], [3.0, 1.0]]
    ids = [1, 2, UNKNOWN_ID, 3, 4, 7]
    labels = est.process(Step(1.0, 1.0, np.array([1.0, 0.0, 0.0]), _obs(z, ids)))
    np.testing.assert_array_equal(labels, [1, -1, -1, -1, -1, 7])
    est.process(Step(2.0, 1.0, np.array([1.0, 0.0, 0.0]), _obs([[4.0, 0.1]], [UNKNOWN_ID])))
    est.finalize()
    d = est.diagnostics()
    assert d["invalid_observations"] == 3 and d["unknown_id_dropped"] == 2 and d["observations_used"] == 2
    assert d["factors"] == 1 + 2 + 2
    np.testing.assert_array_equal(est.landmark_map().labels, [1, 7])
    assert np.all(np.isfinite(est.landmark_map().xy)) and np.all(np.isfinite(est.trajectory()[0]))


def test_before_finalize_the_estimate_is_dead_reckoning_and_current_pose_has_its_covariance(toolbox0):
    """During the run: the trajectory is dead reckoning (covariances NaN), ``current_pose`` the
    dead-reckoned pose with the covariance the odometry method propagates; after ``finalize``
    the last pose of the solution and its marginal."""
    setup = EstimatorSetup.from_dataset(toolbox0)
    est = make_estimator("batch", setup)
    assert est.sees_landmark_ids
    odo = make_estimator("odometry", setup)
    for k, step in enumerate(toolbox0.steps[:200]):
        est.process(step)
        odo.process(step)
        if k in (0, 57, 199):
            pose, cov = est.current_pose()
            ref_pose, ref_cov = odo.current_pose()
            np.testing.assert_allclose(pose, ref_pose, atol=1e-9)
            np.testing.assert_allclose(cov, ref_cov, rtol=1e-9, atol=1e-15)
    assert np.trace(ref_cov[:2, :2]) > np.trace(odo.trajectory()[1][20, :2, :2]) > 0  # it grows
    poses, covs = est.trajectory()
    np.testing.assert_allclose(poses, odo.trajectory()[0], atol=1e-9)
    assert np.all(np.isnan(covs)) and np.all(np.isnan(est.landmark_map().cov))
    np.testing.assert_allclose(est.current_pose()[0], poses[-1])
    est.finalize()
    pose, cov = est.current_pose()
    final_poses, final_covs = est.trajectory()
    np.testing.assert_array_equal(pose, final_poses[-1])
    np.testing.assert_array_equal(cov, final_covs[-1])
    assert np.all(np.isfinite(cov)) and np.trace(cov[:2, :2]) < np.trace(ref_cov[:2, :2])  # the landmarks helped


def test_config_is_validated():
    with pytest.raises(ValidationError):
        BatchEstimator(_setup(OdometryModel(), RangeBearingSensor()), {"optimiser": "lm"})
    with pytest.raises(ValidationError):
        BatchEstimator(_setup(OdometryModel(), RangeBearingSensor()), {"initialisation": "truth"})


def test_failing_marginals_fall_back_to_qr_then_to_nan(monkeypatch, toolbox0):
    steps = toolbox0.steps[:400]
    setup = EstimatorSetup.from_dataset(toolbox0)
    est, _ = _solve(setup, steps)
    _, reference = est.trajectory()

    def broken(*args, **kwargs):
        raise RuntimeError("Indeterminant linear system (simulated)")

    monkeypatch.setattr(batch_module.gtsam, "Marginals", broken)
    est, _ = _solve(setup, steps)
    d = est.diagnostics()
    assert d["covariance_method"] == "isam2-qr" and "simulated" in d["warnings"][0]
    np.testing.assert_allclose(est.trajectory()[1], reference, rtol=1e-6, atol=1e-12)
    monkeypatch.setattr(batch_module.gtsam, "ISAM2", broken)
    est, _ = _solve(setup, steps, {"initialisation": "isam2"})
    d = est.diagnostics()
    assert d["covariance_method"] == "none" and d["initialisation_used"] == "odometry"
    assert len(d["warnings"]) == 3
    assert np.all(np.isnan(est.trajectory()[1])) and np.all(np.isnan(est.landmark_map().cov))
    assert np.isfinite(d["final_error"])


def test_non_finite_control_is_refused_and_process_after_finalize_raises():
    est = BatchEstimator(_setup(OdometryModel(), RangeBearingSensor()))
    with pytest.raises(ValueError, match="non-finite"):
        est.process(Step(1.0, 1.0, np.array([np.nan, 0.0, 0.0])))
    est.process(Step(1.0, 1.0, np.array([1.0, 0.0, 0.0])))
    est.finalize()
    with pytest.raises(RuntimeError, match="after finalize"):
        est.process(Step(2.0, 1.0, np.array([1.0, 0.0, 0.0])))
    assert est.trajectory()[0].shape == (2, 3)


def test_worse_isam2_start_falls_back_to_odometry(monkeypatch, toolbox0):
    """iSAM2's Gauss–Newton can diverge at a large loop closure: such a start is not used."""

    def diverged(self, **settings):
        values = gtsam.Values(self.initial)
        values.update(pose_key(10), gtsam.Pose2(1e6, 0.0, 0.0))
        return values

    monkeypatch.setattr(FullSlamProblem, "isam2_estimate", diverged)
    est, _ = _solve(EstimatorSetup.from_dataset(toolbox0), toolbox0.steps[:300], {"initialisation": "isam2", "covariances": False})
    d = est.diagnostics()
    assert d["initialisation_used"] == "odometry" and "worse than dead reckoning" in d["warnings"][0]
    assert d["initial_error"] == d["odometry_error"]


def test_auto_initialisation_retries_from_isam2_when_lm_does_not_converge(toolbox0, toolbox0_batch):
    steps = toolbox0.steps
    setup = EstimatorSetup.from_dataset(toolbox0)
    est, _ = _solve(setup, steps, {"max_iterations": 2, "covariances": False})  # default "auto"
    d = est.diagnostics()
    assert d["initialisation"] == "auto" and d["initialisation_used"] == "isam2"
    assert "did not converge" in d["warnings"][0]
    assert d["odometry_start_iterations"] == 2
    assert d["final_error"] < d["odometry_start_final_error"]
    reference = toolbox0_batch.diagnostics()
    assert reference["initialisation_used"] == "odometry" and reference["iterations"] < 100
    assert d["final_error"] == pytest.approx(reference["final_error"], rel=1e-6)


@pytest.mark.slow
def test_auto_initialisation_escapes_a_local_minimum_from_dead_reckoning():
    """On the I-SLSJF 8240-step world LM from dead reckoning converges (in few iterations) to a
    local minimum 62 m off; its χ² is implausible, so ``auto`` solves again from iSAM2."""
    from submap_slam.datasets import data_dir

    dataset = load_dataset(f"islsjf:{data_dir() / 'islsjf' / '8240_data_50_local_maps'}")
    result = run("batch", dataset)
    assert result.diagnostics["initialisation_used"] == "isam2"
    assert result.diagnostics["odometry_start_final_error"] > 100 * result.diagnostics["final_error"]
    assert evaluate(result, dataset)["ate"] < 0.5


# --------------------------------------------------------------------------- the split: fusion core, estimator


def test_the_fusion_core_imports_no_estimator_and_the_methods_import_no_gtsam():
    """``fusion.batch`` and ``fusion.isam2`` import first in a fresh interpreter and load nothing
    of ``submap_slam.estimators`` (no import cycle); the method modules import no gtsam."""
    code = ("import sys, submap_slam.fusion.batch, submap_slam.fusion.isam2; "
            "print(sorted(m for m in sys.modules if m.startswith('submap_slam.estimators')))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]"
    code = "import submap_slam.estimators.isam2 as m; print(m.ISAM2Estimator.name)"
    assert subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.strip() == "isam2"
    for module in (estimators_batch, estimators_isam2):
        tree = ast.parse(Path(module.__file__).read_text())
        names = {a.name for n in ast.walk(tree) if isinstance(n, ast.Import) for a in n.names}
        names |= {n.module for n in ast.walk(tree) if isinstance(n, ast.ImportFrom) and n.module}
        assert names and not any(name.split(".")[0] == "gtsam" for name in names), module.__name__


def test_full_slam_problem_alone_gives_arrays_sorted_by_landmark_id():
    """The fusion core without the estimator layer, on noise-free data: landmarks first seen in
    the order 7, 2 come back sorted by id with their own positions; the initial values read with
    NaN covariances; the solution is the truth with finite marginals, and solving again returns it."""
    sensor, motion = RangeBearingSensor(0.1, 0.01, max_range=100), OdometryModel()
    landmarks = {7: np.array([4.0, 3.0]), 2: np.array([6.0, -2.0])}
    truth = [np.array([1.0, 0.5, 0.3])]
    problem = FullSlamProblem(sensor, truth[0], np.zeros((3, 3)))
    for seen in ([7], [7, 2], [2]):
        u = np.array([1.0, 0.1, 0.2])
        truth.append(motion.predict(truth[-1], u, 1.0))
        delta, cov = motion.relative_motion(u, 1.0, motion.noise_cov(u, 1.0))
        problem.add_step(delta, cov, sensor.observe(truth[-1], np.array([landmarks[i] for i in seen])), np.array(seen))
    assert problem.num_steps == 3
    np.testing.assert_allclose(problem.dead_reckoning(), np.array(truth), atol=1e-12)
    initial = problem.read(problem.initial)
    np.testing.assert_array_equal(initial.landmark_ids, [2, 7])
    np.testing.assert_allclose(initial.landmark_xy, [landmarks[2], landmarks[7]], atol=1e-12)
    assert initial.pose_covs.shape == (4, 3, 3) and np.all(np.isnan(initial.pose_covs))
    assert initial.landmark_covs.shape == (2, 2, 2) and np.all(np.isnan(initial.landmark_covs))
    solution = problem.solve(initialisation="odometry")
    assert solution.values is problem.solution
    np.testing.assert_allclose(solution.poses, np.array(truth), atol=1e-9)
    np.testing.assert_array_equal(solution.landmark_ids, [2, 7])
    np.testing.assert_allclose(solution.landmark_xy, [landmarks[2], landmarks[7]], atol=1e-9)
    assert np.all(np.isfinite(solution.pose_covs)) and np.all(np.isfinite(solution.landmark_covs))
    assert problem.diagnostics["final_error"] < 1e-12 and problem.diagnostics["covariance_method"] == "marginals"
    again = problem.solve(initialisation="isam2")
    assert again.values is problem.solution
    np.testing.assert_array_equal(again.landmark_covs, solution.landmark_covs)
