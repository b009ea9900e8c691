"""Loop-closure candidates too small to match alone are matched as one map: the landmarks of
consecutive old submaps carried into one frame (``SubmapMatcher._regions`` / ``_region_map``)."""

from __future__ import annotations

from collections import Counter

import numpy as np

from submap_slam.estimators.submap import SubmapConfig
from submap_slam.estimators.submap.matching import SubmapMatcher
from submap_slam.estimators.submap.record import Submap
from submap_slam.estimators.submap.relocalisation import UnanchoredPieces
from submap_slam.geometry import compose, inverse, transform_points

END_POSES = [np.array([4.0, 0.5, 0.3]), np.array([3.5, -0.4, 0.5]), np.array([4.2, 0.2, -0.2])]
END_COV = np.diag([0.05**2, 0.04**2, np.radians(1.0) ** 2])
LANDMARK_COV = np.diag([0.02**2, 0.03**2])


class Bases:
    """The fusion strategy as the matcher reads it: base ``i`` in the world."""

    def __init__(self, poses):
        self.poses = poses

    def base(self, i: int) -> np.ndarray:
        return self.poses[i]


def _submap(index: int, landmarks: np.ndarray, labels: list[int]) -> Submap:
    m = len(landmarks)
    cov = np.zeros((3 + 2 * m, 3 + 2 * m))
    cov[:3, :3] = END_COV
    for k in range(m):
        cov[3 + 2 * k:5 + 2 * k, 3 + 2 * k:5 + 2 * k] = LANDMARK_COV
    state = np.concatenate([END_POSES[index], landmarks.ravel()])
    return Submap(index, 0, state, cov, np.array(labels), np.zeros((1, 3)), np.zeros((1, 3, 3)))


def _scene():
    """Three consecutive submaps seeing 2, 3 and 2 world landmarks (landmark 2 seen by the first
    two), and the matcher that knows their chain and their landmarks' global ids."""
    bases = [np.zeros(3)]
    for end in END_POSES:
        bases.append(compose(bases[-1], end))
    world = np.array([[2.0, 3.0], [3.0, -2.0], [6.0, 2.5], [8.0, -1.0], [9.5, 3.0], [12.0, 1.0], [13.0, -2.5]])
    seen = [[0, 2], [2, 3, 4], [5, 6]]  # all fewer than the 4 pairings a match needs
    submaps = [_submap(i, transform_points(inverse(bases[i]), world[ids]), [10 * i + k for k in range(len(ids))])
               for i, ids in enumerate(seen)]
    matcher = SubmapMatcher(SubmapConfig(), known=False, fusion=Bases(bases), pieces=UnanchoredPieces(), counts=Counter())
    for submap, ids in zip(submaps, seen):
        matcher.add_sequential(submap)
        for label, g in zip(submap.labels.tolist(), ids):
            matcher.global_of[label] = g
    return world, bases, submaps, matcher


def test_a_region_is_the_members_landmarks_in_the_reference_frame_once_each():
    world, bases, submaps, matcher = _scene()
    run = [(i, np.eye(3)) for i in range(3)]
    region = matcher._region_map(run, submaps)
    assert region.index == 1  # the member with the most landmarks
    assert sorted(region.gids.tolist()) == [0, 2, 3, 4, 5, 6]  # landmark 2 (seen twice) once
    expected = transform_points(inverse(bases[1]), world[region.gids])
    np.testing.assert_allclose(region.landmarks, expected, atol=1e-12)
    own = np.isin(region.gids, [2, 3, 4])  # the reference's own landmarks: their own covariance
    np.testing.assert_allclose(region.landmark_covs[own], np.broadcast_to(LANDMARK_COV, (3, 2, 2)), atol=1e-15)


def test_a_members_landmark_covariance_adds_its_base_uncertainty_along_the_chain():
    """Against a finite-difference Jacobian of ``T ⊕ p`` in ``T``, ``T`` the member's base in
    the reference frame with the chain's covariance."""
    world, bases, submaps, matcher = _scene()
    region = matcher._region_map([(i, np.eye(3)) for i in range(3)], submaps)
    row = int(np.flatnonzero(region.gids == 6)[0])  # landmark 6, seen by submap 2 only
    T, C = matcher.chain.relative(1, 2)
    p = transform_points(inverse(bases[2]), world[6:7])[0]
    J = np.empty((2, 3))
    for k in range(3):
        step = np.zeros(3)
        step[k] = 1e-6
        J[:, k] = (transform_points(T + step, p[None])[0] - transform_points(T - step, p[None])[0]) / 2e-6
    c, s = np.cos(T[2]), np.sin(T[2])
    R = np.array([[c, -s], [s, c]])
    np.testing.assert_allclose(region.landmark_covs[row], R @ LANDMARK_COV @ R.T + J @ C @ J.T, rtol=1e-6)


def test_only_consecutive_small_candidates_are_joined():
    _, _, submaps, matcher = _scene()
    cov = np.eye(3)
    # all three are small (< 4 landmarks): one run
    assert [[i for i, _ in run] for run in matcher._regions([(0, cov), (1, cov), (2, cov)], submaps)] == [[0, 1, 2]]
    # not consecutive: two runs, each too small alone → dropped
    assert matcher._regions([(0, cov), (2, cov)], submaps) == []
    # a candidate large enough to match alone stays alone
    big = _submap(1, np.arange(10.0).reshape(5, 2), [100, 101, 102, 103, 104])
    runs = matcher._regions([(0, cov), (1, cov), (2, cov)], [submaps[0], big, submaps[2]])
    assert [[i for i, _ in run] for run in runs] == [[1]]
    # a prior too wide to gate (matched without it) is never joined
    wide = np.diag([1e6, 1e6, 1.0])
    assert matcher._regions([(0, cov), (1, wide), (2, cov)], submaps) == []


def _region_match(spacing: float, sigma: float):
    """Five landmarks on a ring of radius ``spacing`` held by two small old submaps, seen again by
    a new submap at a known relative pose; every covariance ``sigma²``."""
    from submap_slam.estimators.submap.matching import RegionMap

    angles = np.linspace(0.0, 2 * np.pi, 5, endpoint=False) + 0.3
    points = spacing * np.column_stack([np.cos(angles), np.sin(angles)]) * np.array([1.0, 0.6])
    truth = np.array([1.0, -0.5, 0.4])  # the new base in the region's frame
    covs = np.tile(np.eye(2) * sigma**2, (5, 1, 1))
    region = RegionMap(0, points, covs, np.arange(5), (0, 1))
    new_points = transform_points(inverse(truth), points)
    state = np.concatenate([np.zeros(3), new_points.ravel()])
    new = Submap(5, 0, state, np.eye(13) * sigma**2, np.arange(5), np.zeros((1, 3)), np.zeros((1, 3, 3)))
    matcher = SubmapMatcher(SubmapConfig(), known=False, fusion=None, pieces=None, counts=Counter())
    return matcher.match(region, new, truth, np.diag([0.5**2, 0.5**2, 0.05**2]))


def test_a_region_match_must_be_significant():
    """The same five pairings: significant when the landmarks are far apart for their noise,
    not when they crowd (chance matches of five would then be common)."""
    match, info = _region_match(spacing=20.0, sigma=0.05)
    assert match is not None and len(match.pairs) == 5 and info["false_alarms"] <= 0.01
    match, info = _region_match(spacing=2.0, sigma=0.3)
    assert match is None and info["reason"] == "not significant (a region of small submaps)"
    assert info["false_alarms"] > 0.01
