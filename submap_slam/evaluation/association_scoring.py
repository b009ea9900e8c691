"""Association quality of a run, scored against the simulator's landmark ids.

Two levels, each a small function of what a run leaves behind:

- :func:`association_scores` — local association, from a :class:`~submap_slam.runner.Result`:
  which detection went to which landmark of the final map, against the true id of every
  detection (``Result.observation_labels`` and ``Result.observation_ids``).
- :func:`map_agreement` — two maps of one place without common ids (two runs on different
  logs of one scene): matched one-to-one by the project's matcher, and their distances.
- :func:`loop_closure_scores` — loop closures between submaps (method ``submap``): whether each
  closure puts the landmarks of one submap onto the same true landmarks of the other, with its
  relative-pose error against the true bases beside; :func:`loop_closures_from_result` reads
  the closures (accepted, or all proposed) from the run's diagnostics.

Definitions used by :func:`association_scores`:

- A detection is **assigned** when its final label (``observation_labels``, after
  ``final_labels``) is a landmark of the final map (``Result.landmarks.labels``). A label that
  is not in the map — a provisional landmark pruned before confirmation, one dropped when its
  submap closed — counts as not assigned: the map never used it. ``-1`` is not assigned either.
- **Correspondence** label → true id, by majority: the true id of a map landmark is the most
  frequent ``observation_ids`` value among the detections assigned to it, clutter
  (``UNKNOWN_ID``) included as a value; ties go to the id seen first in the stream. This is
  the rule of ``Result.landmark_truth_ids``. A landmark whose majority is clutter is **spurious**.
- An assigned detection is **correct** when it is real (its true id is not ``UNKNOWN_ID``) and
  its landmark corresponds to its true id. Assigned clutter and real detections assigned to a
  landmark of another true id are false positives.
- ``precision = correct / assigned``; ``recall = correct / real detections`` — a real
  detection left unassigned, or assigned wrongly, counts against recall. Clutter left
  unassigned counts in neither.
- **Duplicates**: map landmarks beyond the first that correspond to one true id (one true
  landmark split into several); **merged**: map landmarks to which at least two true landmarks
  each contributed ``merge_min_detections`` or more detections (several true landmarks fused into
  one; a single stray detection is a false positive, not a merge).

Precision and recall are per detection, so a duplicated landmark does not lower them (each copy
gets correct detections): read them with the duplicate count beside.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from typing import Any, Protocol

import numpy as np
from scipy.spatial import cKDTree

from ..association.ccda import match_maps
from ..geometry import between, compose, inverse, inverse_transform_points, transform_points, wrap_angle
from ..stream import UNKNOWN_ID

__all__ = [
    "AssociationScores",
    "LoopClosures",
    "LoopClosureScores",
    "MapAgreement",
    "association_scores",
    "map_agreement",
    "loop_closure_scores",
    "loop_closures_from_result",
]


class _LabelledRun(Protocol):
    """What :func:`association_scores` reads of a run (a :class:`~submap_slam.runner.Result`)."""

    observation_labels: np.ndarray
    observation_ids: np.ndarray
    landmarks: Any  # has ``labels (M,)``


@dataclass(frozen=True)
class AssociationScores:
    """Local association quality of one run (definitions: module docstring).

    Attributes:
        detections: all detections of the stream.
        real_detections: those with a true landmark id.
        clutter_detections: those from clutter (``UNKNOWN_ID``).
        assigned: detections assigned to a landmark of the final map.
        correct: assigned real detections whose landmark corresponds to their true id.
        clutter_assigned: clutter detections assigned to a landmark (false positives).
        wrong_landmark: real detections assigned to a landmark of another true id (false positives).
        unassigned_real: real detections not assigned (rejected, or their landmark pruned).
        precision: ``correct / assigned`` (NaN when nothing is assigned).
        recall: ``correct / real_detections`` (NaN without real detections).
        map_landmarks: landmarks of the final map.
        true_landmarks_seen: distinct true ids among the real detections.
        true_landmarks_mapped: distinct true ids that some map landmark corresponds to.
        duplicate_landmarks: map landmarks beyond the first for their true id.
        merged_landmarks: map landmarks holding two or more true landmarks.
        spurious_landmarks: map landmarks whose majority is clutter.
    """

    detections: int
    real_detections: int
    clutter_detections: int
    assigned: int
    correct: int
    clutter_assigned: int
    wrong_landmark: int
    unassigned_real: int
    precision: float
    recall: float
    map_landmarks: int
    true_landmarks_seen: int
    true_landmarks_mapped: int
    duplicate_landmarks: int
    merged_landmarks: int
    spurious_landmarks: int

    def as_dict(self) -> dict[str, float]:
        return asdict(self)


def association_scores(result: _LabelledRun, merge_min_detections: int = 2) -> AssociationScores:
    """Score the local associations of ``result`` against the true detection ids.

    Args:
        result: a run's :class:`~submap_slam.runner.Result`; read are ``observation_labels``
            ``(N,)`` (final labels, ``-1``: unused), ``observation_ids`` ``(N,)`` (true ids,
            ``UNKNOWN_ID`` for clutter) and ``landmarks.labels`` ``(M,)``.
        merge_min_detections: detections each of two true landmarks must have contributed to a
            map landmark for it to count as merged (≥ 1).

    Raises:
        ValueError: the label and id arrays differ in length, or ``merge_min_detections < 1``.
    """
    labels = np.asarray(result.observation_labels, dtype=np.int64)
    ids = np.asarray(result.observation_ids, dtype=np.int64)
    map_labels = np.asarray(result.landmarks.labels, dtype=np.int64)
    if labels.shape != ids.shape or labels.ndim != 1:
        raise ValueError(f"observation_labels {labels.shape} and observation_ids {ids.shape} must be equal-length 1-D arrays")
    if merge_min_detections < 1:
        raise ValueError(f"merge_min_detections must be at least 1, got {merge_min_detections}")
    real = ids != UNKNOWN_ID
    assigned = np.isin(labels, map_labels)
    owner = _majority(labels[assigned], ids[assigned])  # map label → true id (labels with detections)
    owner_of_detection = np.array([owner[lb] for lb in labels[assigned].tolist()], dtype=np.int64)
    correct_assigned = (ids[assigned] == owner_of_detection) & real[assigned]
    n_assigned, n_correct, n_real = int(assigned.sum()), int(correct_assigned.sum()), int(real.sum())

    owners = np.array([owner.get(lb, UNKNOWN_ID) for lb in map_labels.tolist()], dtype=np.int64)
    with_detections = np.isin(map_labels, labels[assigned])
    owned = owners[with_detections & (owners != UNKNOWN_ID)]
    true_mapped = np.unique(owned)
    return AssociationScores(
        detections=len(ids),
        real_detections=n_real,
        clutter_detections=int(len(ids) - n_real),
        assigned=n_assigned,
        correct=n_correct,
        clutter_assigned=int(np.count_nonzero(assigned & ~real)),
        wrong_landmark=int(np.count_nonzero(real[assigned] & ~correct_assigned)),
        unassigned_real=int(np.count_nonzero(real & ~assigned)),
        precision=n_correct / n_assigned if n_assigned else math.nan,
        recall=n_correct / n_real if n_real else math.nan,
        map_landmarks=len(map_labels),
        true_landmarks_seen=len(np.unique(ids[real])),
        true_landmarks_mapped=len(true_mapped),
        duplicate_landmarks=int(len(owned) - len(true_mapped)),
        merged_landmarks=_merged_count(labels[assigned & real], ids[assigned & real], merge_min_detections),
        spurious_landmarks=int(np.count_nonzero(with_detections & (owners == UNKNOWN_ID))),
    )


def _majority(labels: np.ndarray, ids: np.ndarray) -> dict[int, int]:
    """Label → most frequent id among its detections ``(n,)``; ties to the id seen first."""
    if len(labels) == 0:
        return {}
    pairs, first, counts = np.unique(np.column_stack([labels, ids]), axis=0, return_index=True, return_counts=True)
    order = np.lexsort((first, -counts, pairs[:, 0]))  # per label: most detections, then earliest
    pairs = pairs[order]
    head = np.concatenate([[True], pairs[1:, 0] != pairs[:-1, 0]])
    return dict(zip(pairs[head, 0].tolist(), pairs[head, 1].tolist()))


def _merged_count(labels: np.ndarray, ids: np.ndarray, min_detections: int) -> int:
    """Labels with at least two distinct ids of ``min_detections`` detections or more each."""
    if len(labels) == 0:
        return 0
    pairs, counts = np.unique(np.column_stack([labels, ids]), axis=0, return_counts=True)
    strong = pairs[counts >= min_detections, 0]
    _, per_label = np.unique(strong, return_counts=True)
    return int(np.count_nonzero(per_label >= 2))


# --------------------------------------------------------------------------- two maps


@dataclass(frozen=True)
class MapAgreement:
    """How closely two maps of one place agree (see :func:`map_agreement`).

    Attributes:
        matched: landmarks paired one-to-one.
        reference_landmarks, other_landmarks: the sizes of the two maps.
        transform: ``(3,)`` ``[m, m, rad]``, the other map's frame in the reference's, fitted to
            the pairs.
        median, rms, p90: distances [m] between paired landmarks after ``transform``.
    """

    matched: int
    reference_landmarks: int
    other_landmarks: int
    transform: np.ndarray
    median: float
    rms: float
    p90: float

    def as_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["transform"] = self.transform.tolist()
        return d


def map_agreement(reference: Any, other: Any, prior: np.ndarray, prior_cov: np.ndarray, config: Any = None) -> MapAgreement | None:
    """Pair the landmarks of two maps of one place with no ids in common, and measure their
    distances: CCDA with a pose prior (:func:`~submap_slam.association.ccda.match_maps`, each
    landmark in at most one pair, every pair within its gate and jointly compatible).

    Args:
        reference, other: the maps (``LandmarkMap``: ``xy (M, 2)``, ``cov (M, 2, 2)``, each in
            its own world frame).
        prior: ``(3,)`` rough pose of ``other``'s world frame in ``reference``'s (two runs
            that start at one place: the offset between the points they track).
        prior_cov: ``(3, 3)`` its covariance.
        config: ``CCDAConfig`` (defaults when ``None``).

    Returns:
        The agreement, or ``None`` when the matcher finds no consistent set of pairs.
    """
    match, _ = match_maps(reference.xy, reference.cov, other.xy, other.cov, config, prior=prior, prior_cov=prior_cov)
    if match is None:
        return None
    a, b = match.pairs.T
    distance = np.hypot(*(reference.xy[a] - transform_points(match.transform, other.xy[b])).T)
    return MapAgreement(len(a), len(reference.xy), len(other.xy), np.asarray(match.transform, dtype=float),
                        float(np.median(distance)), float(np.sqrt(np.mean(distance**2))), float(np.percentile(distance, 90)))


# --------------------------------------------------------------------------- loop closures


@dataclass(frozen=True)
class LoopClosures:
    """The accepted loop closures of a submap run, with what checking them needs.

    Attributes:
        edges: ``(L, 2)`` int, submap indices ``(i, j)``, ``i < j``, of each closure.
        transforms: ``(L, 3)`` ``[m, m, rad]``, the closure's estimate of base ``j``'s pose in
            base ``i``'s frame (the relative pose the matcher fitted).
        base_pose_index: ``(n,)`` int, for each submap ``i``, the index in the run's pose
            sequence (``0 … K``) of its base, i.e. ``Submap.first_pose``.
    """

    edges: np.ndarray
    transforms: np.ndarray
    base_pose_index: np.ndarray


def loop_closures_from_result(result: Any, proposed: bool = False) -> LoopClosures:
    """The loop closures of a finished ``submap`` run, from ``Result.diagnostics``.

    Args:
        result: a :class:`~submap_slam.runner.Result` of the ``submap`` method.
        proposed: ``False``: the closures it accepted (fused into the graph; diagnostics
            ``loop_edges`` / ``loop_transforms``). ``True``: every closure the matcher proposed,
            before the pairwise-consistency check (``loop_proposal_edges`` /
            ``loop_proposal_transforms``; the accepted ones when PCM is off).

    Raises:
        ValueError: the result is not from the ``submap`` method.
    """
    d = result.diagnostics
    prefix = "loop_proposal" if proposed else "loop"
    if f"{prefix}_edges" not in d:
        raise ValueError(f"the result has no '{prefix}_edges' diagnostic: loop closures exist only in a 'submap' run")
    edges = np.asarray(d[f"{prefix}_edges"], dtype=np.int64).reshape(-1, 2)
    transforms = np.asarray(d[f"{prefix}_transforms"], dtype=float).reshape(-1, 3)
    # each transform is the higher-numbered base in the lower one's frame, whatever the edge's order
    return LoopClosures(np.sort(edges, axis=1), transforms, np.asarray(d["submap_first_poses"], dtype=np.int64))


@dataclass(frozen=True)
class LoopClosureScores:
    """Loop closures checked against the truth (criterion: :func:`loop_closure_scores`).

    Attributes:
        closures: closures scored.
        correct: those that put the landmarks of the newer submap onto themselves.
        false: ``closures − correct``.
        precision: ``correct / closures`` (NaN without closures).
        self_match: ``(L,)`` for each closure, the fraction of the newer submap's landmarks it
            puts nearest to themselves (NaN when the submap was given no real detection).
        translation_errors: ``(L,)`` m, ``|t|`` of the error pose ``⊖T_true ⊕ T``.
        rotation_errors: ``(L,)`` rad, ``|θ|`` of the same error pose.
        is_correct: ``(L,)`` bool.
        revisits: submaps that share at least ``min_shared`` true landmarks with an older
            submap other than the previous one (a place seen again: what loop closing is for).
        recognised: those of them given at least one correct closure to an older submap.
        recall: ``recognised / revisits`` (NaN without revisits). Per submap, not per pair:
            one correct closure ties a revisiting submap to the old map, and the matcher stops
            at ``loop_closure.max_closures`` of them.
    """

    closures: int
    correct: int
    false: int
    precision: float
    self_match: np.ndarray
    translation_errors: np.ndarray
    rotation_errors: np.ndarray
    is_correct: np.ndarray
    revisits: int
    recognised: int
    recall: float

    def as_dict(self) -> dict[str, float]:
        """The counts, precision and recall (the per-closure arrays left out)."""
        return {"closures": self.closures, "correct": self.correct, "false": self.false, "precision": self.precision,
                "revisits": self.revisits, "recognised": self.recognised, "recall": self.recall}


def loop_closure_scores(closures: LoopClosures, result: _LabelledRun, dataset: Any, min_shared: int = 3) -> LoopClosureScores:
    """Check each closure against the truth: does it put the same landmarks on each other?

    A closure ``(i, j)`` with transform ``T`` (base ``j`` in base ``i``'s frame) claims that a
    landmark seen at ``q`` in base ``j``'s frame lies at ``x_i ⊕ T ⊕ q`` in the world
    (``x_i`` the true pose of base ``i``). For each true landmark the newer submap ``j`` was given
    detections of (real detections of its steps, ``base_pose_index[j] ≤ k < base_pose_index[j + 1]``,
    with a label), ``q`` is its true position in the true base ``j`` frame; the closure pairs it
    with itself when the true landmark nearest to the claimed position is that same landmark.
    The closure is **correct** when it does so for more than half of them.

    This is the test of the correspondence, not of the fit's accuracy: a closure onto a twin
    place (an aliased world) or shifted by one landmark spacing (a dense world) moves the
    landmarks onto others and is false; a correct pairing fitted a metre off in a sparse world
    is correct (its pose error is reported beside, in ``translation_errors`` and
    ``rotation_errors``).

    Args:
        closures: the closures (:func:`loop_closures_from_result`).
        result: the run's :class:`~submap_slam.runner.Result` (``observation_labels`` and
            ``observation_ids`` are read).
        dataset: the run's :class:`~submap_slam.stream.Dataset`, with ground truth (its steps
            give the detections per step, its truth the poses and landmarks).
        min_shared: true landmarks two submaps must both have been given detections of for the
            newer one to count as a revisit (recall); 3, CCDA's smallest clique.

    Raises:
        ValueError: the dataset has no truth, the detection counts disagree with ``result``, or
            a closure names a submap or pose that does not exist.
    """
    truth = dataset.truth
    if truth is None:
        raise ValueError(f"dataset {dataset.name!r} has no ground truth to score loop closures against")
    per_step = np.array([len(step.observations) for step in dataset.steps], dtype=np.int64)
    labels = np.asarray(result.observation_labels, dtype=np.int64)
    ids = np.asarray(result.observation_ids, dtype=np.int64)
    if per_step.sum() != len(labels) or len(labels) != len(ids):
        raise ValueError(
            f"the dataset has {per_step.sum()} detections, the result {len(labels)} labels and {len(ids)} ids"
        )
    poses = np.asarray(truth.poses, dtype=float)
    edges = np.asarray(closures.edges, dtype=np.int64).reshape(-1, 2)
    transforms = np.asarray(closures.transforms, dtype=float).reshape(-1, 3)
    first = np.asarray(closures.base_pose_index, dtype=np.int64)
    if len(edges) and (edges.min() < 0 or edges.max() >= len(first)):
        raise ValueError(f"loop closure edges name submaps outside 0..{len(first) - 1}")
    if len(first) and (first.min() < 0 or first.max() >= len(poses)):
        raise ValueError(f"base_pose_index must lie in 0..{len(poses) - 1} (the true poses)")

    step_of = np.repeat(np.arange(len(per_step)), per_step)  # step of every detection
    seen = (labels >= 0) & (ids != UNKNOWN_ID)
    row_of = {int(t): r for r, t in enumerate(np.asarray(truth.landmark_ids).tolist())}
    tree = cKDTree(truth.landmarks) if len(truth.landmarks) else None
    bases = poses[first]
    submap_of = np.searchsorted(first, step_of, side="right") - 1  # submap of every detection
    given: list[set[int]] = [set() for _ in range(len(first))]  # true landmarks each submap was given detections of
    for s, t in np.unique(np.stack([submap_of[seen], ids[seen]]), axis=1).T.tolist():  # one pass, not one per submap
        if t in row_of:
            given[s].add(t)
    self_match = np.full(len(edges), np.nan)
    for n, ((i, j), T) in enumerate(zip(edges.tolist(), transforms)):
        rows = np.array([row_of[t] for t in sorted(given[j])], dtype=np.int64)
        if len(rows) == 0 or tree is None:
            continue
        q = inverse_transform_points(bases[j], truth.landmarks[rows])
        claimed = transform_points(compose(bases[i], T), q)
        _, nearest = tree.query(claimed)
        self_match[n] = float(np.mean(nearest == rows))
    ok = np.nan_to_num(self_match, nan=0.0) > 0.5
    true_rel = between(bases[edges[:, 0]], bases[edges[:, 1]])
    error = compose(inverse(true_rel), transforms)
    total, correct = len(edges), int(ok.sum())
    revisiting = {j for j in range(len(first)) if any(len(given[j] & given[i]) >= min_shared for i in range(j - 1))}
    recognised = revisiting & {j for (_, j), right in zip(edges.tolist(), ok.tolist()) if right}
    return LoopClosureScores(
        closures=total,
        correct=correct,
        false=total - correct,
        precision=correct / total if total else math.nan,
        self_match=self_match,
        translation_errors=np.hypot(error[:, 0], error[:, 1]),
        rotation_errors=np.abs(wrap_angle(error[:, 2])),
        is_correct=ok,
        revisits=len(revisiting),
        recognised=len(recognised),
        recall=len(recognised) / len(revisiting) if revisiting else math.nan,
    )
