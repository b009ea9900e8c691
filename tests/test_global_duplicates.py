"""Global landmarks that are one object, merged after the global solve
(``estimators/submap/duplicates.py``): hand-made cases, a brute-force comparison, and a
simulated world whose small submaps leave duplicates that loop closures do not join."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.stats import chi2

from submap_slam.datasets.random_worlds import random_world
from submap_slam.estimators.submap.duplicates import duplicate_pairs
from submap_slam.evaluation.association_scoring import association_scores
from submap_slam.runner import run

GATE = float(chi2.ppf(0.999, 2))  # duplicate_confidence


def _joint(sigmas: np.ndarray, correlation: float) -> np.ndarray:
    """A joint covariance ``(2M, 2M)`` of M landmarks, x and y independent, every pair of
    landmarks correlated by ``correlation`` (a shared frame error)."""
    m = len(sigmas)
    corr = np.full((m, m), correlation) + (1 - correlation) * np.eye(m)
    cov_1d = corr * np.outer(sigmas, sigmas)
    return np.kron(cov_1d, np.eye(2))


def _difference_from(gids: np.ndarray, joint: np.ndarray):
    row = {int(g): k for k, g in enumerate(gids)}

    def difference(pairs: np.ndarray) -> np.ndarray:
        out = []
        for a, b in pairs.tolist():
            ia, ib = 2 * row[a], 2 * row[b]
            out.append(joint[ia:ia + 2, ia:ia + 2] + joint[ib:ib + 2, ib:ib + 2]
                       - joint[ia:ia + 2, ib:ib + 2] - joint[ib:ib + 2, ia:ia + 2])
        return np.array(out).reshape(-1, 2, 2)
    return difference


def _marginals(joint: np.ndarray) -> np.ndarray:
    m = joint.shape[0] // 2
    return np.array([joint[2 * k:2 * k + 2, 2 * k:2 * k + 2] for k in range(m)])


def _never_together(a: int, b: int) -> bool:
    return False


def test_two_copies_of_one_object_are_merged_and_a_distant_landmark_is_not():
    gids = np.array([4, 9, 12])
    xy = np.array([[0.0, 0.0], [0.05, -0.03], [6.0, 1.0]])
    joint = _joint(np.array([0.3, 0.3, 0.3]), 0.9)  # difference σ = 0.3·√(2·0.1) = 0.13 m
    pairs = duplicate_pairs(gids, xy, _marginals(joint), _never_together, _difference_from(gids, joint), GATE)
    assert pairs.tolist() == [[4, 9]]


def test_the_cross_covariance_decides_two_close_landmarks_of_a_well_known_frame():
    """Two landmarks 0.5 m apart, each 1 m uncertain in the world but known 0.045 m apart from
    each other (correlation 0.999): two objects. Without the correlation they would pass."""
    gids = np.array([1, 2])
    xy = np.array([[0.0, 0.0], [0.5, 0.0]])
    correlated = _joint(np.array([1.0, 1.0]), 0.999)
    assert len(duplicate_pairs(gids, xy, _marginals(correlated), _never_together,
                               _difference_from(gids, correlated), GATE)) == 0
    independent = _joint(np.array([1.0, 1.0]), 0.0)
    assert len(duplicate_pairs(gids, xy, _marginals(independent), _never_together,
                               _difference_from(gids, independent), GATE)) == 1


def test_an_ambiguous_pair_and_a_pair_one_submap_holds_are_left_apart():
    gids = np.array([1, 2, 3])
    xy = np.array([[0.0, 0.0], [0.1, 0.0], [0.2, 0.0]])  # 1 fits 2, 2 fits 3, 1 fits 3
    joint = _joint(np.array([0.2, 0.2, 0.2]), 0.5)
    assert len(duplicate_pairs(gids, xy, _marginals(joint), _never_together, _difference_from(gids, joint), GATE)) == 0
    pair = np.array([1, 2])
    joint2 = _joint(np.array([0.2, 0.2]), 0.5)
    held = duplicate_pairs(pair, xy[:2], _marginals(joint2), lambda a, b: True, _difference_from(pair, joint2), GATE)
    assert len(held) == 0


@pytest.mark.parametrize("seed", range(20))
def test_the_pairs_are_those_a_brute_force_search_finds(seed):
    """Random scenes (clusters of copies, random correlated covariances): the pruned search
    returns exactly the pairs that pass the exact test over all pairs, each compatible with no third."""
    rng = np.random.default_rng(seed)
    m = 30
    centres = rng.uniform(0, 12, (18, 2))
    xy = centres[rng.integers(0, 18, m)] + rng.normal(0, 0.05, (m, 2))
    A = rng.normal(0, 0.1, (2 * m, 2 * m)) / np.sqrt(m) + np.kron(rng.normal(0, 0.3, (m, 1)) @ np.ones((1, m)), np.ones((2, 2))) * 0.1
    joint = A @ A.T + np.eye(2 * m) * 0.002  # 0–6 pairs a scene (seeds 0–19: 42 in all)
    gids = np.arange(100, 100 + m)
    held = {frozenset(p) for p in rng.integers(100, 100 + m, (10, 2)).tolist()}
    together = lambda a, b: frozenset((a, b)) in held  # noqa: E731
    difference = _difference_from(gids, joint)
    found = duplicate_pairs(gids, xy, _marginals(joint), together, difference, GATE)

    all_pairs = np.array([(a, b) for a in range(m) for b in range(a + 1, m)
                          if not together(int(gids[a]), int(gids[b]))])
    cov = difference(gids[all_pairs])
    delta = xy[all_pairs[:, 0]] - xy[all_pairs[:, 1]]
    d2 = np.einsum("ki,ki->k", delta, np.linalg.solve(cov, delta[..., None])[..., 0])
    compatible = all_pairs[d2 <= GATE]
    partners = np.bincount(compatible.ravel(), minlength=m)
    expected = compatible[(partners[compatible[:, 0]] == 1) & (partners[compatible[:, 1]] == 1)]
    assert sorted(map(tuple, found.tolist())) == sorted(map(tuple, gids[expected].tolist()))


def test_a_world_of_small_submaps_ends_with_one_landmark_per_object():
    """Random world 0 (sparse landmarks, submaps of a few each): loop closures leave 19
    duplicates of 55 landmarks; the merges after the solve leave at most 3, and merge no two
    objects."""
    world = random_world(0, 3000, 400)
    config = {"local": {"association": {"mode": "nn"}}}
    merged = association_scores(run("submap", world, config))
    kept = association_scores(run("submap", world, {**config, "merge_duplicates": False}))
    assert kept.duplicate_landmarks > 10
    assert merged.duplicate_landmarks <= 3
    assert merged.merged_landmarks == kept.merged_landmarks  # no two objects joined by the merges


def test_the_pairs_difference_covariances_are_the_joint_marginals(monkeypatch):
    """The grouped joint marginals equal GTSAM's joint of each pair asked alone (the path taken
    for sets larger than MAX_JOINT_KEYS), and a difference's covariance is read off them."""
    from submap_slam.estimators import EstimatorSetup, make_estimator
    from submap_slam.fusion import graph as graph_module

    world = random_world(0, 600, 400)
    estimator = make_estimator("submap", EstimatorSetup.from_dataset(world),
                               {"local": {"association": {"mode": "nn"}}, "merge_duplicates": False})
    run(estimator, world)
    gids, _, marginal = estimator.fusion.landmark_map(estimator.matching.canonical, estimator.fusion.covariances(), None)
    rng = np.random.default_rng(0)
    pairs = np.array([sorted(rng.choice(gids, 2, replace=False)) for _ in range(15)])
    grouped = estimator.fusion.landmark_difference_covariances(pairs)
    monkeypatch.setattr(graph_module, "MAX_JOINT_KEYS", 1)
    alone = estimator.fusion.landmark_difference_covariances(pairs)
    np.testing.assert_allclose(grouped, alone, rtol=0, atol=1e-7 * np.abs(alone).max())  # two eliminations, one round-off
    assert np.all(np.linalg.eigvalsh(grouped) > 0)
    # against the marginals: Var(a − b) = Σa + Σb − 2 Cab, so it differs from Σa + Σb
    row = {int(g): k for k, g in enumerate(gids)}
    independent = np.array([marginal[row[a]] + marginal[row[b]] for a, b in pairs.tolist()])
    assert np.max(np.abs(grouped - independent)) > 1e-3 * np.max(np.abs(independent))
