"""Submap SLAM against the batch optimum, the plain EKF and itself (known ids vs CCDA)."""

from dataclasses import replace

import numpy as np
import pytest

from submap_slam.datasets import ProceduralWorldConfig, ToolboxWorldConfig, simulate
from submap_slam.estimators import EstimatorSetup, make_estimator
from submap_slam.evaluation import evaluate, metrics
from submap_slam.runner import run

KNOWN = {"local": {"association": {"mode": "known"}}, "closing": {"max_landmarks": 12}}
LANDMARKS_ONLY = {"max_landmarks": 12, "max_heading_sigma": None, "max_distance_ranges": None}
"""Closing on landmarks alone, for the tests of matching between submaps: with the default distance
bound too, the local filter of one submap of this world (nn, jcbb and rjc alike) doubles one
landmark (a detection at 24 m falls outside the gate of its copy), which those tests would count
as a wrong match between submaps."""
CCDA = {"local": {"association": {"mode": "nn"}}, "closing": LANDMARKS_ONLY}


def test_every_step_and_detection_is_used_in_exactly_one_submap(two_loops):
    estimator = make_estimator("submap", EstimatorSetup.from_dataset(two_loops), KNOWN)
    for step in two_loops.steps:
        estimator.process(step)
    estimator.finalize()
    submaps = estimator.submaps
    assert len(submaps) > 5
    # the chain of local paths covers the run with no gap and no overlap
    assert submaps[0].first_pose == 0
    for a, b in zip(submaps, submaps[1:]):
        assert b.first_pose == a.first_pose + len(a.poses) - 1
    assert submaps[-1].first_pose + len(submaps[-1].poses) - 1 == len(two_loops.steps)
    # each submap starts at its own origin with zero covariance, and respects the bound
    for s in submaps:
        assert np.array_equal(s.poses[0], np.zeros(3)) and not s.pose_covs[0].any()
        assert len(s.labels) <= 12 + 8  # closed at the first scan that reaches 12
    used = sum(estimator.counts[k] for k in ("local_matched", "local_new", "local_rejected"))
    assert used == sum(len(s.observations) for s in two_loops.steps) - estimator.invalid_observations
    poses, covs = estimator.trajectory()
    assert poses.shape == (len(two_loops.steps) + 1, 3) and covs.shape == (len(poses), 3, 3)


@pytest.mark.parametrize("fusion, path_bound, map_bound", [("joint", 1.25, 1.25), ("pose_graph", 2.0, 3.0)])
def test_known_association_accuracy_relative_to_the_batch_optimum(two_loops, batch_optimum, fusion, path_bound, map_bound):
    """Joint fusion keeps all the information and reaches the optimum; the pose graph keeps
    only relative poses between submaps and its map is each submap's map moved by its base."""
    result = evaluate(run("submap", two_loops, {**KNOWN, "fusion": fusion}), two_loops)
    assert result["ate"] <= path_bound * batch_optimum["ate"]
    assert result["landmark_rmse"] <= map_bound * batch_optimum["landmark_rmse"]


def test_ccda_finds_the_loop_closures_and_matches_known_association(two_loops, batch_optimum):
    known = run("submap", two_loops, KNOWN)
    ccda = run("submap", two_loops, CCDA)
    assert ccda.diagnostics["loop_accepted"] >= 5
    scores = evaluate(ccda, two_loops)
    assert scores["ate"] <= 1.25 * batch_optimum["ate"]
    # CCDA right ⇒ the same global map as with the ids: one landmark per true landmark, each
    # where the known-association run put it within its uncertainty (the NN gates drop a few
    # ambiguous detections the ids keep, so the two are not identical), and the same accuracy.
    assert scores["landmarks"] == scores["landmarks_matched"] == len(known.landmarks)
    known_at = {i: (xy, np.sqrt(np.trace(c))) for i, xy, c in zip(known.landmarks.labels.tolist(), known.landmarks.xy, known.landmarks.cov)}
    offsets = np.array([np.hypot(*(xy - known_at[t][0])) / known_at[t][1]
                        for xy, t in zip(ccda.landmarks.xy, ccda.landmark_truth_ids.tolist())])
    assert np.all(offsets < 1.5)
    reference = evaluate(known, two_loops)
    assert scores["ate"] <= 1.15 * reference["ate"]
    assert scores["landmark_rmse"] <= 1.15 * reference["landmark_rmse"]


@pytest.mark.parametrize("local_mode", ["jcbb", "rjc"])
def test_jcbb_between_submaps_closes_the_loops_like_ccda(two_loops, batch_optimum, local_mode):
    config = {"local": {"association": {"mode": local_mode}}, "closing": LANDMARKS_ONLY,
              "loop_closure": {"matcher": "jcbb"}}
    result = run("submap", two_loops, config)
    assert result.diagnostics["loop_accepted"] >= 5
    scores = evaluate(result, two_loops)
    assert scores["landmarks"] == scores["landmarks_matched"]  # no duplicated landmark
    assert scores["ate"] <= 1.25 * batch_optimum["ate"]


def test_beats_the_plain_ekf_on_a_large_loop_world():
    """A road lattice of blocks, driven for long: the plain EKF drifts and turns overconfident."""
    dataset = simulate(ProceduralWorldConfig(n_landmarks=60, n_steps=6000, observe_every=2), seed=1)
    ekf = evaluate(run("ekf", dataset, {"association": {"mode": "known"}}), dataset)
    submap = evaluate(run("submap", dataset, {"local": {"association": {"mode": "known"}}}), dataset)
    assert submap["ate"] < 0.7 * ekf["ate"]


def test_final_global_estimate_is_consistent_over_a_monte_carlo():
    runs = 10
    nees = []
    for seed in range(runs):
        dataset = simulate(ToolboxWorldConfig(), seed=seed)
        result = run("submap", dataset, KNOWN)
        nees.append(metrics.pose_nees(result.poses, result.pose_covs, dataset.truth.poses))
    anees = metrics.anees(np.array(nees))
    lo, hi = metrics.anees_bounds(runs, 3)
    assert lo < np.nanmean(anees) < hi
    assert np.nanmean((anees > lo) & (anees < hi)) > 0.8


def test_smoothed_path_and_covariances_agree_with_the_batch_marginals(two_loops):
    """Each submap path is re-solved with the other submaps' information as a prior: poses and
    covariances should match the full problem's (to first order; the local EKF linearises at
    filtered states, so not exactly)."""
    submap = run("submap", two_loops, KNOWN)
    batch = run("batch", two_loops)
    later = slice(50, None)  # the first poses are anchored: covariances near zero
    sigma_ratio = np.sqrt(np.trace(submap.pose_covs[later, :2, :2], axis1=1, axis2=2)
                          / np.trace(batch.pose_covs[later, :2, :2], axis1=1, axis2=2))
    assert np.all((sigma_ratio > 0.85) & (sigma_ratio < 1.15))
    offset = np.hypot(*(submap.poses[later, :2] - batch.poses[later, :2]).T)
    sigma = np.sqrt(np.trace(batch.pose_covs[later, :2, :2], axis1=1, axis2=2))
    assert np.all(offset < 0.5 * sigma)
    order = np.argsort(batch.landmarks.labels)
    assert np.array_equal(np.sort(submap.landmarks.labels), batch.landmarks.labels[order])
    landmark_ratio = np.sqrt(np.trace(submap.landmarks.cov, axis1=1, axis2=2)
                             / np.trace(batch.landmarks.cov[order], axis1=1, axis2=2))
    assert np.all((landmark_ratio > 0.85) & (landmark_ratio < 1.15))


@pytest.mark.parametrize("fusion", ["joint", "pose_graph"])
def test_a_single_submap_after_smoothing_is_the_batch_solution(fusion):
    """With one submap, the smoothed solve is the full problem: path and map are the batch
    optimum's, not the filter's (whose map does not fit the smoothed path)."""
    dataset = simulate(ToolboxWorldConfig(), seed=2)
    closing = {"max_landmarks": 10_000, "max_heading_sigma": None, "max_distance_ranges": None}
    config = {"local": {"association": {"mode": "known"}}, "closing": closing, "fusion": fusion}
    submap = run("submap", dataset, config)
    batch = run("batch", dataset)
    assert submap.diagnostics["submaps"] == 1
    order = np.argsort(batch.landmarks.labels)
    assert np.array_equal(submap.landmarks.labels, batch.landmarks.labels[order])
    np.testing.assert_allclose(submap.landmarks.xy, batch.landmarks.xy[order], atol=1e-4)
    np.testing.assert_allclose(submap.landmarks.cov, batch.landmarks.cov[order], rtol=1e-3, atol=1e-9)
    np.testing.assert_allclose(submap.poses, batch.poses, atol=1e-4)
    # the filter's own map (what the submap reported before) is measurably elsewhere
    filtered = run("ekf", dataset, {"association": {"mode": "known"}})
    by_label = dict(zip(batch.landmarks.labels.tolist(), batch.landmarks.xy))
    gaps = [np.hypot(*(xy - by_label[g])) for g, xy in zip(filtered.landmarks.labels.tolist(), filtered.landmarks.xy)]
    assert np.median(gaps) > 1e-2


def test_without_global_marginals_it_warns_and_falls_back_to_chained_covariances(monkeypatch):
    from submap_slam.fusion.graph import IncrementalGraph

    def failing(self, key_sets):
        self.warnings.append("global covariances unavailable, the graph is ill-conditioned: test")
        return None

    monkeypatch.setattr(IncrementalGraph, "joint_covariances", failing)
    dataset = simulate(ToolboxWorldConfig(), seed=0)
    with pytest.warns(RuntimeWarning, match="composed along the submap graph"):
        result = run("submap", dataset, KNOWN)
    scores = evaluate(result, dataset)
    assert np.all(np.isfinite(result.pose_covs)) and scores["ate"] < 0.5
    assert 0.5 < scores["pose_nees"] < 6.0  # dead-reckoned between bases: rough, not wild


def test_an_ill_posed_local_smoothing_problem_falls_back_to_the_filtered_path(monkeypatch):
    import submap_slam.fusion.strategies as strategies

    calls = []

    def failing(*args, **kwargs):
        calls.append(1)
        raise RuntimeError("Indeterminate linear system detected")

    monkeypatch.setattr(strategies, "smooth_submap", failing)
    dataset = simulate(ToolboxWorldConfig(), seed=0)
    result = run("submap", dataset, KNOWN)
    assert result.diagnostics["unsmoothed_submaps"] == len(calls) > 0
    assert "path not smoothed" in result.diagnostics["warnings"]
    assert np.all(np.isfinite(result.poses)) and evaluate(result, dataset)["ate"] < 0.5


def test_solving_every_few_closures_reaches_the_same_final_estimate(two_loops, monkeypatch):
    from submap_slam.fusion.graph import IncrementalGraph

    calls = []
    update = IncrementalGraph.update
    monkeypatch.setattr(IncrementalGraph, "update", lambda self: (calls.append(1), update(self))[1])
    every_closure = run("submap", two_loops, KNOWN)
    n_every = len(calls)
    calls.clear()
    every_fourth = run("submap", two_loops, {**KNOWN, "update_every": 4})
    submaps = every_closure.diagnostics["submaps"]
    assert n_every == submaps + 1  # one per closure, one in the final batch solve
    assert len(calls) == submaps // 4 + 1
    np.testing.assert_allclose(every_fourth.poses, every_closure.poses, atol=1e-4)
    np.testing.assert_allclose(every_fourth.pose_covs, every_closure.pose_covs, rtol=1e-3, atol=1e-6)


def test_known_ids_solve_at_gaps_that_grow_with_the_map(two_loops, monkeypatch):
    from submap_slam.fusion.strategies import JointFusion

    fused_at_solve = []
    update = JointFusion.update
    monkeypatch.setattr(JointFusion, "update", lambda self: (fused_at_solve.append(len(self._submaps)), update(self))[1])
    every_closure = run("submap", two_loops, {**KNOWN, "update_fraction": 0.0})
    assert fused_at_solve == list(range(1, every_closure.diagnostics["submaps"] + 1)) == list(range(1, 21))
    fused_at_solve.clear()
    growing = run("submap", two_loops, {**KNOWN, "update_fraction": 0.5, "update_fraction_from": 4})
    # every closure up to 4 submaps, then once n − last ≥ (n − 4) / 2
    assert fused_at_solve == [1, 2, 3, 4, 5, 6, 8, 12, 20]
    assert growing.diagnostics["global_solves"] == 9
    np.testing.assert_allclose(growing.poses, every_closure.poses, atol=1e-4)
    np.testing.assert_allclose(growing.pose_covs, every_closure.pose_covs, rtol=1e-3, atol=1e-6)


def test_the_growing_schedule_is_for_known_ids_only(two_loops):
    config = {"update_fraction": 0.5, "update_fraction_from": 0}
    setup = EstimatorSetup.from_dataset(two_loops)
    known = make_estimator("submap", setup, {**KNOWN, **config})
    nn = make_estimator("submap", setup, {**CCDA, **config})
    known._last_solve = nn._last_solve = 10
    assert not known._solve_due(11) and nn._solve_due(11)  # 1 < 0.5 × 11; nn: every closure


def test_the_growing_schedule_frees_isam2_past_its_start(two_loops):
    every, growing = (make_estimator("submap", EstimatorSetup.from_dataset(two_loops), {**KNOWN, **config})
                      for config in ({"update_fraction": 0.0}, {"update_fraction": 0.5, "update_fraction_from": 4}))
    for step in two_loops.steps:
        every.process(step)
        growing.process(step)
    assert every.fusion.graph.solver == "isam2" and every.fusion.graph.isam is not None
    assert growing.fusion.graph.solver == "gauss_newton" and growing.fusion.graph.isam is None


def test_fused_submaps_release_their_joint_covariance_and_keep_the_marginals(two_loops):
    estimator = make_estimator("submap", EstimatorSetup.from_dataset(two_loops), KNOWN)
    for step in two_loops.steps:
        estimator.process(step)
    *fused, last = estimator.submaps
    assert last.cov is not None  # the next submap's matching reads it
    assert all(s.cov is None for s in fused)
    kept = fused[-1]
    full = replace(kept, cov=np.eye(3 + 2 * len(kept.labels)), marginals=None)  # any joint covariance
    released = full.released()
    assert released.cov is None and released.released() is released
    np.testing.assert_array_equal(released.end_cov, full.end_cov)
    np.testing.assert_array_equal(released.landmark_covs, full.landmark_covs)
    with pytest.raises(ValueError):
        released.landmark_block(np.array([0]))
