"""Duplicated landmarks with unknown association: two landmarks of one local map that are one
object are merged when the submap closes."""

from collections import Counter

import numpy as np
import pytest

from submap_slam.datasets import ToolboxWorldConfig, load_dataset, simulate
from submap_slam.ekf import EKFSlam
from submap_slam.estimators import EstimatorSetup
from submap_slam.estimators.submap.config import SubmapConfig
from submap_slam.estimators.submap.local import LocalMap
from submap_slam.evaluation import evaluate
from submap_slam.evaluation.association_scoring import association_scores, loop_closure_scores, loop_closures_from_result
from submap_slam.runner import run


def _two_landmark_filter(a, A, b, B):
    """A filter whose robot is exact and whose two landmarks are independent: means ``a``, ``b``
    ``(2,)``, covariances ``A``, ``B`` ``(2, 2)``."""
    ekf = EKFSlam(np.zeros(3), np.zeros((3, 3)), capacity=2)
    ekf.num_landmarks = 2
    ekf._labels[:2] = [10, 11]
    ekf._slot_of_label = {10: 0, 11: 1}
    ekf.x[3:5], ekf.x[5:7] = a, b
    ekf.P[3:5, 3:5], ekf.P[5:7, 5:7] = A, B
    return ekf


def test_merging_two_independent_estimates_gives_their_information_weighted_fusion():
    a, A = np.array([1.0, 2.0]), np.array([[0.04, 0.01], [0.01, 0.09]])
    b, B = np.array([1.3, 1.8]), np.array([[0.16, 0.0], [0.0, 0.01]])
    ekf = _two_landmark_filter(a, A, b, B)
    d2 = ekf.merge(0, 1)
    info = np.linalg.inv(A) + np.linalg.inv(B)
    fused_cov = np.linalg.inv(info)
    fused = fused_cov @ (np.linalg.solve(A, a) + np.linalg.solve(B, b))
    assert ekf.num_landmarks == 1 and ekf.labels.tolist() == [10]
    np.testing.assert_allclose(ekf.x[3:5], fused, atol=1e-12)
    np.testing.assert_allclose(ekf.P[3:5, 3:5], fused_cov, atol=1e-12)
    np.testing.assert_allclose(d2, (a - b) @ np.linalg.solve(A + B, a - b), rtol=1e-12)
    np.testing.assert_allclose(ekf.P[:3, :3], 0.0, atol=1e-15)  # the exact robot is untouched


def test_merging_keeps_the_correlation_with_the_robot():
    """With a correlated robot the merge is the conditional Gaussian given ``l_a = l_b``."""
    rng = np.random.default_rng(0)
    M = rng.normal(size=(7, 7))
    P = M @ M.T + 0.1 * np.eye(7)
    x = rng.normal(size=7)
    ekf = EKFSlam(np.zeros(3), np.zeros((3, 3)), capacity=2)
    ekf.num_landmarks = 2
    ekf._labels[:2] = [0, 1]
    ekf._slot_of_label = {0: 0, 1: 1}
    ekf.x[:] = x
    ekf.P[:] = P
    x[2] = ekf.x[2]
    ekf.merge(0, 1)
    H = np.zeros((2, 7))
    H[:, 3:5], H[:, 5:7] = np.eye(2), -np.eye(2)
    S = H @ P @ H.T
    K = P @ H.T @ np.linalg.inv(S)
    x_c = x - K @ (H @ x)
    P_c = P - K @ S @ K.T
    keep = [0, 1, 2, 3, 4]
    np.testing.assert_allclose(ekf.x[:2], x_c[:2], atol=1e-10)
    np.testing.assert_allclose(ekf.x[3:5], x_c[3:5], atol=1e-10)
    np.testing.assert_allclose(ekf.P, P_c[np.ix_(keep, keep)], atol=1e-10)


@pytest.mark.parametrize(("separation", "merged"), [(2.0, True), (4.0, False)])
def test_a_closing_submap_merges_by_the_covariance_of_the_difference(separation, merged):
    """Two landmarks with unit covariances and a cross-covariance ``C`` (``C ≠ Cᵀ``): their
    difference has covariance ``2I − C − Cᵀ = 0.4 I``, so d² = separation² / 0.4: 10 (merged,
    the χ²₂ bound at 1 − 10⁻⁶ is 27.6) or 40 (kept apart). ``2I − 2C``, which ignores that
    ``C`` is not symmetric, would give 1.4 and 5.5, and merge both."""
    world = simulate(ToolboxWorldConfig(), seed=0)
    local = LocalMap(EstimatorSetup.from_dataset(world), SubmapConfig(), False, Counter(), [])
    ekf = local.filter.ekf
    ekf._reserve(2)
    ekf.num_landmarks = 2
    ekf._labels[:2] = [0, 1]
    ekf._slot_of_label = {0: 0, 1: 1}
    ekf.x[3:] = [0.0, 0.0, separation, 0.0]
    C = np.array([[0.8, 0.5], [-0.5, 0.8]])
    ekf.P[:] = 0.0
    ekf.P[3:, 3:] = np.block([[np.eye(2), C], [C.T, np.eye(2)]])
    aliases = local._merge_duplicates()
    assert (aliases == {1: 0}) if merged else (aliases == {} and ekf.num_landmarks == 2)


@pytest.fixture(scope="module")
def small_submaps():
    """The two-lap toolbox world cut into submaps of 4 m of travel (148 submaps, a few landmarks each)."""
    world = simulate(ToolboxWorldConfig(loops=2), seed=3)
    config = {"local": {"association": {"mode": "nn"}}, "closing": {"max_distance": 4.0}}
    return world, run("submap", world, config)


def test_small_submaps_keep_one_landmark_per_object(small_submaps):
    world, result = small_submaps
    scores = association_scores(result)
    assert result.diagnostics["loop_accepted"] >= 5
    assert scores.map_landmarks == scores.true_landmarks_seen
    assert scores.merged_landmarks == 0
    known = evaluate(run("submap", world, {"closing": {"max_distance": 4.0}}), world)
    assert evaluate(result, world)["ate"] <= 1.25 * known["ate"]


def test_islsjf_8240_without_ids_has_no_more_than_5_percent_duplicates(datasets_dir):
    """I-SLSJF 8240 with the ids withheld: before the local merge, 664 landmarks for 612 (55 of
    the 66 duplicates inside one submap, their pairs at a median d² of 22: the local filters are
    overconfident on this world); with it 645 (1.054). Since CCDA's heading test found the
    closures a half-turned row of beacons had hidden: 634 (1.036, ATE 6.0 → 1.4 m), at the cost
    of one wrong closure of 12 (a clique shifted along a row, consistent with its prior and with
    the other closures): precision 0.992, was 1.000. The world is a 3 m lattice: that closure,
    one lattice step off, had a rival as large, and CCDA's uniqueness test now rejects it: every
    accepted closure is correct."""
    world = load_dataset(f"islsjf:{datasets_dir / 'islsjf' / '8240_data_50_local_maps'}")
    # relocalisation off: this is the test of association, not of the kidnap detector
    result = run("submap", world, {"local": {"association": {"mode": "nn"}}, "relocalisation": {"enabled": False}})
    scores = association_scores(result)
    assert scores.map_landmarks <= 1.05 * scores.true_landmarks_seen
    assert scores.precision >= 0.99
    closures = loop_closure_scores(loop_closures_from_result(result), result, world)
    assert closures.closures >= 10 and closures.false == 0
