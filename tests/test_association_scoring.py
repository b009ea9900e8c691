"""Association metrics (``submap_slam.evaluation.association_scoring``): hand-made runs with known
answers, and real runs whose answers are known (known association is perfect)."""

from __future__ import annotations

import math
import warnings
from types import SimpleNamespace

import numpy as np
import pytest

from submap_slam.datasets import load_dataset
from submap_slam.estimators import EstimatorSetup, make_estimator
from submap_slam.evaluation.association_scoring import (
    LoopClosures,
    association_scores,
    loop_closure_scores,
    loop_closures_from_result,
)
from submap_slam.runner import run
from submap_slam.stream import UNKNOWN_ID, GroundTruth, Observations, Step

U = UNKNOWN_ID


def labelled(labels, ids, map_labels) -> SimpleNamespace:
    """A Result-like object with only what association_scores reads."""
    return SimpleNamespace(
        observation_labels=np.array(labels, dtype=np.int64),
        observation_ids=np.array(ids, dtype=np.int64),
        landmarks=SimpleNamespace(labels=np.array(map_labels, dtype=np.int64)),
    )


# --------------------------------------------------------------------------- local association, by hand


def hand_made():
    #        d0  d1  d2  d3  d4  d5  d6  d7  d8  d9  d10 d11 d12 d13
    labels = [10, 10, 10, 11, 11, 12, 12, 13, 13, -1, 99, -1, 10, -1]
    ids = [0, 0, 1, 1, 1, 1, 1, U, U, 2, 2, U, 1, 3]
    # 10: ids 0,0,1,1 → tie, 0 seen first → owner 0 (d2, d12 wrong), and a merge of 0 and 1.
    # 11, 12: both id 1 → one duplicate. 13: clutter → spurious. 14: in the map, never assigned.
    # 99: not in the map (pruned) → d10 unassigned.
    return labelled(labels, ids, [10, 11, 12, 13, 14])


def test_hand_made_scores() -> None:
    s = association_scores(hand_made())
    assert (s.detections, s.real_detections, s.clutter_detections) == (14, 11, 3)
    assert s.assigned == 10  # d0–d8 and d12
    assert s.correct == 6  # d0, d1, d3, d4, d5, d6
    assert (s.clutter_assigned, s.wrong_landmark, s.unassigned_real) == (2, 2, 3)
    assert s.precision == pytest.approx(6 / 10)
    assert s.recall == pytest.approx(6 / 11)
    assert (s.map_landmarks, s.true_landmarks_seen, s.true_landmarks_mapped) == (5, 4, 2)
    assert (s.duplicate_landmarks, s.merged_landmarks, s.spurious_landmarks) == (1, 1, 1)


def test_merge_needs_enough_detections_of_each_landmark() -> None:
    assert association_scores(hand_made(), merge_min_detections=3).merged_landmarks == 0
    assert association_scores(hand_made(), merge_min_detections=1).merged_landmarks == 1
    with pytest.raises(ValueError, match="merge_min_detections"):
        association_scores(hand_made(), merge_min_detections=0)


def test_majority_tie_goes_to_the_id_seen_first() -> None:
    # Landmark 6 stands for id 0; landmark 5 has two detections of id 0 and two of id 1.
    first_zero = association_scores(labelled([5, 5, 5, 5, 6, 6, 6], [0, 1, 0, 1, 0, 0, 0], [5, 6]))
    first_one = association_scores(labelled([5, 5, 5, 5, 6, 6, 6], [1, 0, 0, 1, 0, 0, 0], [5, 6]))
    assert first_zero.duplicate_landmarks == 1  # 5 stands for id 0 too
    assert first_one.duplicate_landmarks == 0  # 5 stands for id 1
    assert first_zero.correct == first_one.correct == 5
    majority = association_scores(labelled([5, 5, 5, 6, 6, 6], [1, 0, 0, 0, 0, 0], [5, 6]))
    assert majority.duplicate_landmarks == 1 and majority.correct == 5  # a majority beats order


def test_perfect_and_empty_runs() -> None:
    perfect = association_scores(labelled([0, 1, 0, -1], [0, 1, 0, U], [0, 1]))
    assert perfect.precision == perfect.recall == 1.0
    assert perfect.duplicate_landmarks == perfect.merged_landmarks == perfect.spurious_landmarks == 0
    nothing = association_scores(labelled([-1, -1], [3, U], []))
    assert math.isnan(nothing.precision) and nothing.recall == 0.0 and nothing.unassigned_real == 1


def test_mismatched_lengths_are_an_error() -> None:
    with pytest.raises(ValueError, match="observation_labels"):
        association_scores(labelled([0, 1], [0], [0, 1]))


# --------------------------------------------------------------------------- loop closures, by hand


def corridor_scene():
    """A robot driving +x at 1 m per step past two rows of landmarks 2 m apart.

    Poses ``(k, 0, 0)``, ``k = 0 … 15``; landmarks ``(2i, ±3)``; step ``k`` sees those within
    3 m of ``x = k + 1`` along x (labels = ids), except steps 5–9, which see only clutter.
    Submaps begin at poses 0, 5 and 10.
    """
    xs = 2.0 * np.arange(11)
    landmarks = np.concatenate([np.column_stack([xs, np.full(11, 3.0)]), np.column_stack([xs, np.full(11, -3.0)])])
    ids = np.arange(len(landmarks))
    poses = np.column_stack([np.arange(16.0), np.zeros(16), np.zeros(16)])
    steps, labels, obs_ids = [], [], []
    for k in range(15):
        if 5 <= k < 10:
            seen = np.array([U, U], dtype=np.int64)
        else:
            seen = ids[np.abs(landmarks[:, 0] - (k + 1)) <= 3.0]
        steps.append(Step(time=k + 1.0, dt=1.0, control=np.zeros(2),
                          observations=Observations(np.ones(len(seen)), np.zeros(len(seen)), seen)))
        labels.append(np.where(seen >= 0, seen, -1))
        obs_ids.append(seen)
    dataset = SimpleNamespace(name="scene", steps=steps, truth=GroundTruth(poses, ids, landmarks))
    result = SimpleNamespace(observation_labels=np.concatenate(labels), observation_ids=np.concatenate(obs_ids))
    return dataset, result, np.array([0, 5, 10])


def test_loop_closure_onto_the_same_landmarks_is_correct_and_onto_twins_is_false() -> None:
    dataset, result, first = corridor_scene()
    closures = LoopClosures(
        edges=np.array([[0, 2], [0, 2], [0, 2], [0, 1]]),
        transforms=np.array([
            [10.0, 0.0, 0.0],  # the truth
            [10.5, 0.2, 0.02],  # off by half a metre: still each landmark onto itself
            [12.0, 0.0, 0.0],  # one landmark spacing off: onto the neighbours
            [5.0, 0.0, 0.0],  # submap 1 saw only clutter: nothing matched truly
        ]),
        base_pose_index=first,
    )
    s = loop_closure_scores(closures, result, dataset)
    assert (s.closures, s.correct, s.false) == (4, 2, 2)
    assert s.precision == pytest.approx(0.5)
    assert s.is_correct.tolist() == [True, True, False, False]
    assert s.self_match[0] == s.self_match[1] == 1.0
    assert s.self_match[2] < 0.5 and math.isnan(s.self_match[3])
    np.testing.assert_allclose(s.translation_errors[:3], [0.0, math.hypot(0.5, 0.2), 2.0], atol=1e-12)
    np.testing.assert_allclose(s.rotation_errors[:3], [0.0, 0.02, 0.0], atol=1e-12)


def test_loop_closure_recall_counts_the_revisiting_submaps_given_a_correct_closure() -> None:
    """Submaps 0 and 2 of the scene both see the two landmarks at x = 8 m (submap 1 only clutter)."""
    dataset, result, first = corridor_scene()
    right = LoopClosures(np.array([[0, 2]]), np.array([[10.0, 0.0, 0.0]]), first)
    shifted = LoopClosures(np.array([[0, 2]]), np.array([[12.0, 0.0, 0.0]]), first)
    none = LoopClosures(np.zeros((0, 2), int), np.zeros((0, 3)), first)
    s = loop_closure_scores(right, result, dataset, min_shared=2)
    assert (s.revisits, s.recognised, s.recall) == (1, 1, 1.0)
    assert loop_closure_scores(shifted, result, dataset, min_shared=2).recall == 0.0  # a false closure recognises nothing
    assert loop_closure_scores(none, result, dataset, min_shared=2).recall == 0.0
    unrevisited = loop_closure_scores(right, result, dataset, min_shared=3)  # two shared landmarks are not three
    assert unrevisited.revisits == 0 and math.isnan(unrevisited.recall)


def test_no_closures_and_bad_inputs() -> None:
    dataset, result, first = corridor_scene()
    empty = loop_closure_scores(LoopClosures(np.zeros((0, 2), int), np.zeros((0, 3)), first), result, dataset)
    assert empty.closures == 0 and math.isnan(empty.precision)
    with pytest.raises(ValueError, match="outside"):
        loop_closure_scores(LoopClosures(np.array([[0, 3]]), np.zeros((1, 3)), first), result, dataset)
    short = SimpleNamespace(observation_labels=result.observation_labels[:-1], observation_ids=result.observation_ids[:-1])
    with pytest.raises(ValueError, match="detections"):
        loop_closure_scores(LoopClosures(np.array([[0, 2]]), np.zeros((1, 3)), first), short, dataset)
    with pytest.raises(ValueError, match="ground truth"):
        loop_closure_scores(LoopClosures(np.array([[0, 2]]), np.zeros((1, 3)), first), result,
                            SimpleNamespace(name="x", steps=dataset.steps, truth=None))


# --------------------------------------------------------------------------- real runs


@pytest.fixture(scope="module")
def toolbox_with_clutter():
    return load_dataset("sim:toolbox", 0, {"sensor": {"clutter_rate": 2.0}})


def test_nearest_neighbour_on_the_toolbox_world_with_clutter(toolbox_with_clutter) -> None:
    result = run("ekf", toolbox_with_clutter, {"association": {"mode": "nn"}})
    s = association_scores(result)
    assert s.clutter_detections > 500
    assert s.precision > 0.97
    assert 0.9 < s.recall < 1.0  # the 95 % match gate leaves ~5 % of true matches ambiguous (dropped)
    assert s.true_landmarks_mapped == s.true_landmarks_seen
    # The correspondence is that of Result.landmark_truth_ids.
    assigned = np.isin(result.observation_labels, result.landmarks.labels)
    owner = dict(zip(result.landmarks.labels.tolist(), result.landmark_truth_ids.tolist()))
    ok = [owner[lb] == i and i != UNKNOWN_ID for lb, i in
          zip(result.observation_labels[assigned].tolist(), result.observation_ids[assigned].tolist())]
    assert s.correct == sum(ok)


def test_known_association_is_perfect(toolbox_with_clutter) -> None:
    s = association_scores(run("ekf", toolbox_with_clutter, {"association": {"mode": "known"}}))
    assert s.precision == 1.0 and s.recall == 1.0
    assert s.clutter_assigned == s.duplicate_landmarks == s.merged_landmarks == s.spurious_landmarks == 0


def test_submap_loop_closures_read_from_the_result() -> None:
    dataset = load_dataset("sim:corridor", 0, {"dt": 0.2, "observe_every": 2})
    config = {"local": {"association": {"mode": "nn"}}, "closing": {"max_landmarks": 60, "max_distance": 10.0}}
    estimator = make_estimator("submap", EstimatorSetup.from_dataset(dataset), config)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        result = run(estimator, dataset)
    accepted = loop_closures_from_result(result)
    proposed = loop_closures_from_result(result, proposed=True)
    # the same closures as the estimator's own records: its submap graph and its PCM hypotheses
    graph_loops = {tuple(sorted((u, v))) for u, v, data in estimator.matching.graph.edges(data=True) if data["kind"] == "loop"}
    assert set(map(tuple, accepted.edges.tolist())) == graph_loops
    assert [tuple(e) for e in proposed.edges.tolist()] == [(h.i, h.j) for h in estimator.matching.consistency.hypotheses]
    assert np.all(accepted.edges[:, 0] < accepted.edges[:, 1])
    assert len(accepted.edges) >= 10 and len(proposed.edges) >= len(accepted.edges)
    assert np.array_equal(accepted.base_pose_index, [s.first_pose for s in estimator.submaps])
    s = loop_closure_scores(accepted, result, dataset)
    assert s.precision == 1.0 and np.median(s.translation_errors) < 0.2
    # The same closures moved by 5 m along base i's x axis pair the landmarks with others.
    shifted = LoopClosures(accepted.edges, accepted.transforms + [5.0, 0.0, 0.0], accepted.base_pose_index)
    assert loop_closure_scores(shifted, result, dataset).precision < 0.2


def test_loop_closures_of_a_method_without_submaps_are_an_error() -> None:
    result = run("ekf", load_dataset("sim:corridor", 0, {"dt": 0.2, "observe_every": 2}), {"association": {"mode": "nn"}})
    with pytest.raises(ValueError, match="only in a 'submap' run"):
        loop_closures_from_result(result)
