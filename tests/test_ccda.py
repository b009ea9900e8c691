"""CCDA map matching: correspondences and transform with and without a prior, mirror images,
unrelated maps, outliers, exactness of the clique search, and consistency of the covariance."""

import itertools
import math

import networkx as nx
import numpy as np
import pytest
from pydantic import ValidationError
from scipy.stats import chi2

from submap_slam.association.ccda import (
    REASON_AMBIGUOUS,
    REASON_JOINT,
    REASON_MIRROR,
    REASON_TOO_FEW,
    CCDAConfig,
    heading_compatibility,
    match_maps,
    maximum_clique,
    mirror_votes,
    pairwise_compatibility,
)
from submap_slam.geometry import inverse, rotation, transform_points, wrap_angle

PRIOR_COV = np.diag([0.5**2, 0.5**2, np.radians(3.0) ** 2])


def spaced_points(rng, n, extent, min_sep=1.5, avoid=None):
    """``n`` uniform points on a square of side ``extent``, at least ``min_sep`` apart (and from
    the points ``avoid``): landmarks closer than a few σ are indistinguishable by any matcher."""
    taken = [] if avoid is None else list(avoid)
    out = []
    while len(out) < n:
        p = rng.uniform(-extent / 2, extent / 2, 2)
        if not taken or np.min(np.hypot(*(np.array(taken) - p).T)) >= min_sep:
            taken.append(p)
            out.append(p)
    return np.array(out).reshape(n, 2)


def random_covs(rng, n, lo=0.05, hi=0.15):
    """Anisotropic covariances, standard deviations in ``[lo, hi]`` metres, random axes."""
    covs = np.empty((n, 2, 2))
    for k in range(n):
        R = rotation(rng.uniform(-np.pi, np.pi))
        covs[k] = R @ np.diag(rng.uniform(lo, hi, 2) ** 2) @ R.T
    return covs


def noisy(rng, points, covs):
    return points + np.array([rng.multivariate_normal(np.zeros(2), c) for c in covs])


def make_scene(rng, n=40, extent=40.0, outlier_fraction=0.0, extra_a=0, mirror=False):
    """Map A: ``n`` landmarks plus ``extra_a`` that B lacks. Map B: the same ``n`` landmarks in
    a frame at a random pose ``T`` (B's frame in A's frame), shuffled, a fraction replaced by
    other landmarks; ``mirror`` reflects the scene (y → −y) before moving it.

    Returns:
        ``pa, ca, pb, cb, T, true_pairs`` (pairs sorted by A's index).
    """
    truth = spaced_points(rng, n + extra_a, extent)
    T = np.array([rng.uniform(-50, 50), rng.uniform(-50, 50), rng.uniform(-np.pi, np.pi)])
    source = truth[:n].copy()
    if mirror:
        source[:, 1] *= -1.0
    n_out = int(round(outlier_fraction * n))
    replaced = rng.choice(n, n_out, replace=False)
    source[replaced] = spaced_points(rng, n_out, extent, avoid=truth)
    ca, cb = random_covs(rng, n + extra_a), random_covs(rng, n)
    pa = noisy(rng, truth, ca)
    pb = noisy(rng, transform_points(inverse(T), source), cb)
    perm = rng.permutation(n)  # row perm[i] of B is landmark i
    pb[perm], cb[perm] = pb.copy(), cb.copy()
    inliers = np.setdiff1d(np.arange(n), replaced)
    return pa, ca, pb, cb, T, np.stack([inliers, perm[inliers]], axis=1)


def transform_nees(match, T):
    e = match.transform - T
    e[2] = wrap_angle(float(e[2]))
    return float(e @ np.linalg.solve(match.covariance, e))


NEES_GATE = chi2.ppf(0.999, 3)  # "within a few σ" for a 3-dof error


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_no_prior_recovers_every_pair_and_the_transform(seed):
    rng = np.random.default_rng(seed)
    pa, ca, pb, cb, T, true_pairs = make_scene(rng, n=40)
    match, diag = match_maps(pa, ca, pb, cb, CCDAConfig())
    assert diag["reason"] is None and diag["nodes"] == 40 * 40  # every pairing is a node
    assert np.array_equal(match.pairs, true_pairs)
    assert transform_nees(match, T) < NEES_GATE
    assert match.clique_size >= 0.8 * 40 and match.chi2 <= diag["chi2_threshold"]
    assert match.covariance.shape == (3, 3) and np.all(np.linalg.eigvalsh(match.covariance) > 0)


def test_submap_size_without_prior_stays_tractable():
    """60 × 60 landmarks, 3600 nodes, ~10⁵ edges; the timing bound only guards against a blow-up
    of the search (typical: 0.1–0.3 s)."""
    rng = np.random.default_rng(3)
    pa, ca, pb, cb, T, true_pairs = make_scene(rng, n=60, extent=45.0)
    match, diag = match_maps(pa, ca, pb, cb, CCDAConfig())
    assert diag["edges"] > 50_000 and diag["pruned_nodes"] < 100
    assert np.array_equal(match.pairs, true_pairs)
    assert diag["time"] < 5.0


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_prior_recovers_every_pair_with_few_nodes(seed):
    rng = np.random.default_rng(10 + seed)
    pa, ca, pb, cb, T, true_pairs = make_scene(rng, n=40)
    prior = T + rng.multivariate_normal(np.zeros(3), PRIOR_COV)
    match, diag = match_maps(pa, ca, pb, cb, CCDAConfig(), prior=prior, prior_cov=PRIOR_COV)
    assert np.array_equal(match.pairs, true_pairs)
    assert transform_nees(match, T) < NEES_GATE
    assert diag["nodes"] < 4 * 40  # the gate leaves a few candidates per landmark, not 1600
    assert diag["time"] < 1.0  # typically a few milliseconds


@pytest.mark.parametrize("seed", [0, 1])
def test_mirror_image_passes_the_distance_tests_and_is_rejected(seed):
    rng = np.random.default_rng(20 + seed)
    pa, ca, pb, cb, _, mirror_pairs = make_scene(rng, n=30, mirror=True)
    # the mirrored correspondences are (all but a few noise failures) pairwise consistent ...
    adj = pairwise_compatibility(pa, ca, pb, cb, mirror_pairs, 0.99)
    assert adj.sum() >= 0.97 * 30 * 29
    for config in (CCDAConfig(), CCDAConfig(min_clique=4, min_clique_no_prior=None, max_false_alarms=None)):
        match, diag = match_maps(pa, ca, pb, cb, config)
        # ... so the maximum clique is the mirror match, and only the orientation test rejects it
        assert match is None and diag["reason"] == REASON_MIRROR
        assert diag["clique_size"] >= 0.8 * 30
        assert set(map(tuple, diag["clique"].tolist())) <= set(map(tuple, mirror_pairs.tolist()))
        same, opposite = diag["mirror_votes"]
        assert opposite > 10 * max(same, 1)
    # the proper (unmirrored) scene with the same geometry votes the other way
    rng = np.random.default_rng(20 + seed)
    pa, ca, pb, cb, _, pairs = make_scene(rng, n=30)
    same, opposite = mirror_votes(pa[pairs[:, 0]], ca[pairs[:, 0]], pb[pairs[:, 1]], cb[pairs[:, 1]])
    assert same > 10 * max(opposite, 1)


@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_unrelated_maps_are_rejected(seed):
    rng = np.random.default_rng(30 + seed)
    n = 40
    pa, pb = spaced_points(rng, n, 40.0), spaced_points(rng, n, 40.0)
    ca, cb = random_covs(rng, n), random_covs(rng, n)
    match, diag = match_maps(pa, ca, pb, cb, CCDAConfig())
    assert match is None and diag["reason"] == REASON_TOO_FEW
    # chance matches exist (this is why a fixed minimum of 4 would not do without a prior) ...
    loose = CCDAConfig(min_clique_no_prior=None, max_false_alarms=None)
    _, loose_diag = match_maps(pa, ca, pb, cb, loose)
    assert loose_diag["clique_size"] >= 4
    # ... but they are far below the significant size
    assert loose_diag["clique_size"] < diag["significant_size"]


@pytest.mark.parametrize("with_prior", [False, True])
@pytest.mark.parametrize("seed", [0, 1])
def test_outliers_and_unshared_landmarks_leave_exactly_the_inliers(seed, with_prior):
    """30 % of B's landmarks replaced by other landmarks, 10 of A's missing from B."""
    rng = np.random.default_rng(40 + seed)
    pa, ca, pb, cb, T, true_pairs = make_scene(rng, n=40, outlier_fraction=0.3, extra_a=10)
    assert len(true_pairs) == 28 and len(pa) == 50
    kwargs = {}
    if with_prior:
        kwargs = dict(prior=T + rng.multivariate_normal(np.zeros(3), PRIOR_COV), prior_cov=PRIOR_COV)
    match, diag = match_maps(pa, ca, pb, cb, CCDAConfig(), **kwargs)
    assert np.array_equal(match.pairs, true_pairs)
    assert transform_nees(match, T) < NEES_GATE


def _consistent(pa, ca, pb, cb, p, q, gate):
    """Independent scalar form of the pairwise test for pairings ``p = (a1, b1)``, ``q = (a2, b2)``."""
    (a1, b1), (a2, b2) = p, q
    if a1 == a2 or b1 == b2:
        return False
    da, db = pa[a2] - pa[a1], pb[b2] - pb[b1]
    la, lb = math.hypot(*da), math.hypot(*db)
    u, v = da / la, db / lb
    var = u @ (ca[a1] + ca[a2]) @ u + v @ (cb[b1] + cb[b2]) @ v
    return (la - lb) ** 2 <= gate * var


def _largest_consistent_set(pa, ca, pb, cb, gate):
    """Enumerate every injective partial pairing of A and B; the largest pairwise-consistent size."""
    na, nb = len(pa), len(pb)
    ok = {
        (p, q): _consistent(pa, ca, pb, cb, p, q, gate)
        for p in itertools.product(range(na), range(nb))
        for q in itertools.product(range(na), range(nb))
    }
    best = 1
    for size in range(2, min(na, nb) + 1):
        found = False
        for subset_a in itertools.combinations(range(na), size):
            for subset_b in itertools.permutations(range(nb), size):
                pairs = list(zip(subset_a, subset_b))
                if all(ok[p, q] for p, q in itertools.combinations(pairs, 2)):
                    found = True
                    break
            if found:
                break
        if not found:
            break
        best = size
    return best, ok


@pytest.mark.parametrize("seed", range(12))
def test_clique_is_the_largest_pairwise_consistent_set_on_tiny_problems(seed):
    rng = np.random.default_rng(50 + seed)
    na, nb = rng.integers(4, 7, 2)
    # a small, noisy, partly shared scene: many ambiguous pairings
    pa = rng.uniform(0, 6, (na, 2))
    shared = min(na, nb) - int(rng.integers(0, 3))
    T = np.array([1.0, -2.0, rng.uniform(-np.pi, np.pi)])
    pb = np.vstack([transform_points(inverse(T), pa[:shared]), rng.uniform(-4, 4, (nb - shared, 2))])
    ca, cb = random_covs(rng, na, 0.1, 0.4), random_covs(rng, nb, 0.1, 0.4)
    pa, pb = noisy(rng, pa, ca), noisy(rng, pb, cb)
    gate = chi2.ppf(0.99, 1)
    best, ok = _largest_consistent_set(pa, ca, pb, cb, gate)

    nodes = np.array(list(itertools.product(range(na), range(nb))))
    adj = pairwise_compatibility(pa, ca, pb, cb, nodes, 0.99)
    assert all(adj[i, j] == ok[tuple(nodes[i]), tuple(nodes[j])] for i in range(len(nodes)) for j in range(len(nodes)))
    clique, _ = maximum_clique(adj, min_size=2)
    assert len(clique) == best
    config = CCDAConfig(min_clique=2, min_clique_no_prior=None, max_false_alarms=None)
    _, diag = match_maps(pa, ca, pb, cb, config)
    assert diag["clique_size"] == best
    found = [tuple(p) for p in diag["clique"].tolist()]
    assert all(ok[p, q] for p, q in itertools.combinations(found, 2))


@pytest.mark.parametrize("seed", range(6))
def test_maximum_clique_matches_networkx_enumeration(seed):
    """Random graphs with a planted clique; every admissible minimum size gives the exact maximum."""
    rng = np.random.default_rng(60 + seed)
    n = 60
    adj = rng.random((n, n)) < rng.uniform(0.1, 0.5)
    planted = rng.choice(n, int(rng.integers(5, 15)), replace=False)
    adj[np.ix_(planted, planted)] = True
    adj[rng.random((n, n)) < 0.01] = False  # a few missing edges inside the planted clique too
    adj = np.triu(adj, 1)
    adj = adj | adj.T
    graph = nx.from_numpy_array(adj.astype(int))
    omega = max(len(c) for c in nx.find_cliques(graph))
    for min_size in (2, 4, omega):
        clique, _ = maximum_clique(adj, min_size)
        assert len(clique) == omega
        assert adj[np.ix_(clique, clique)].sum() == omega * (omega - 1)
    clique, _ = maximum_clique(adj, omega + 1)  # nothing that large: a smaller clique comes back
    assert len(clique) <= omega


def test_transform_covariance_is_consistent_over_monte_carlo_runs():
    """ANEES of the transform error over 50 seeds inside the two-sided 95 % χ² band."""
    runs, nees, per_dof = 50, [], []
    for seed in range(runs):
        rng = np.random.default_rng(1000 + seed)
        pa, ca, pb, cb, T, true_pairs = make_scene(rng, n=20, extent=30.0)
        match, diag = match_maps(pa, ca, pb, cb, CCDAConfig())
        assert match is not None
        nees.append(transform_nees(match, T))
        per_dof.append(match.chi2 / diag["dof"])
    lo, hi = chi2.ppf([0.025, 0.975], 3 * runs) / runs
    assert lo <= np.mean(nees) <= hi
    assert 0.9 <= np.mean(per_dof) <= 1.1  # the joint statistic is χ²(2m − 3)


def test_joint_compatibility_rejection_drops_pairings_first():
    rng = np.random.default_rng(70)
    pa, ca, pb, cb, T, _ = make_scene(rng, n=8)
    config = CCDAConfig(joint_confidence=1e-12)  # an impossible test: every drop fails
    match, diag = match_maps(pa, ca, pb, cb, config, prior=T, prior_cov=PRIOR_COV)
    assert match is None and diag["reason"] == REASON_JOINT
    assert len(diag["dropped"]) == 8 - config.min_clique


def test_max_candidates_bounds_the_graph_and_keeps_the_match():
    rng = np.random.default_rng(81)
    pa, ca, pb, cb, T, true_pairs = make_scene(rng, n=60, extent=45.0, outlier_fraction=0.2, extra_a=5)
    match, diag = match_maps(pa, ca, pb, cb, CCDAConfig(max_candidates=1000))
    assert diag["nodes"] == 65 * 60 and diag["graph_nodes"] <= 1000
    assert np.array_equal(match.pairs, true_pairs)
    assert transform_nees(match, T) < NEES_GATE


def test_pairwise_table_is_the_same_for_any_node_order():
    rng = np.random.default_rng(90)
    pa, ca, pb, cb, _, _ = make_scene(rng, n=12)
    nodes = np.argwhere(np.ones((12, 12), dtype=bool))  # every pairing: the broadcast path
    full = pairwise_compatibility(pa, ca, pb, cb, nodes, 0.99)
    perm = rng.permutation(len(nodes))[:100]  # any subset, any order: the gather path
    assert np.array_equal(pairwise_compatibility(pa, ca, pb, cb, nodes[perm], 0.99), full[np.ix_(perm, perm)])
    assert np.array_equal(full, full.T) and not full.diagonal().any()


def test_attributes_gate_the_nodes():
    rng = np.random.default_rng(100)
    pa, ca, pb, cb, T, true_pairs = make_scene(rng, n=30)
    diameters = rng.uniform(0.1, 1.0, 30)
    attr_a = diameters + rng.normal(0, 0.02, 30)
    attr_b = np.empty(30)
    attr_b[true_pairs[:, 1]] = diameters[true_pairs[:, 0]] + rng.normal(0, 0.02, 30)
    match, diag = match_maps(pa, ca, pb, cb, CCDAConfig(), attributes_a=attr_a, attributes_b=attr_b, attribute_sigma=0.02)
    assert diag["nodes"] < 0.3 * 30 * 30
    assert np.array_equal(match.pairs, true_pairs)
    # attributes that contradict the geometry leave no consistent hypothesis
    _, diag = match_maps(pa, ca, pb, cb, CCDAConfig(), attributes_a=attr_a, attributes_b=attr_b + 0.5, attribute_sigma=0.02)
    assert diag["reason"] == REASON_TOO_FEW


def test_empty_and_invalid_inputs():
    covs = np.tile(np.eye(2) * 0.01, (5, 1, 1))
    points = np.arange(10.0).reshape(5, 2)
    match, diag = match_maps(np.zeros((0, 2)), np.zeros((0, 2, 2)), points, covs, CCDAConfig())
    assert match is None and diag["reason"] == REASON_TOO_FEW
    with pytest.raises(ValueError):
        match_maps(points, covs[:4], points, covs, CCDAConfig())
    with pytest.raises(ValueError):
        match_maps(points, covs, points, covs, CCDAConfig(), prior=np.zeros(3))
    with pytest.raises(ValueError):
        match_maps(points, covs, points, covs, CCDAConfig(), attributes_a=np.ones(5))
    with pytest.raises(ValidationError):
        CCDAConfig(confidence=1.0)
    with pytest.raises(ValidationError):
        CCDAConfig(min_clique=1)
    with pytest.raises(ValidationError):
        CCDAConfig(unknown=1)


def test_the_clique_search_budget_stops_with_a_clique_and_says_so():
    """A dense random graph where the exact search would take long: the budget stops it; what
    comes back is still a clique, and the diagnostics say it may not be the largest. On a small
    graph the same search is exact (it equals networkx's enumeration of maximal cliques)."""
    rng = np.random.default_rng(0)
    n = 200
    adj = np.triu(rng.random((n, n)) < 0.9, 1)
    adj = adj | adj.T
    clique, info = maximum_clique(adj, 4, 16, max_branches=2000)
    assert info["clique_exact"] is False and info["branches"] == 2001
    assert len(clique) >= info["greedy"]
    assert all(adj[i, j] for i in clique for j in clique if i != j)

    small = np.triu(rng.random((60, 60)) < 0.5, 1)
    small = small | small.T
    clique, info = maximum_clique(small, 4, 16)
    largest = max(len(c) for c in nx.find_cliques(nx.from_numpy_array(small.astype(int))))
    assert info["clique_exact"] is True and len(clique) == largest


def grid_scene(rng, T, sigma=0.05):
    """A 4 × 3 grid of landmarks 3 m apart (symmetric under a half turn about its centre), seen
    in map A's frame and, shuffled, in a frame at ``T``. Returns ``pa, ca, pb, cb, true_pairs,
    turned_pairs`` (``turned``: each landmark paired with its image under the half turn)."""
    gx, gy = np.meshgrid(np.arange(4) * 3.0, np.arange(3) * 3.0)
    truth = np.column_stack([gx.ravel(), gy.ravel()])
    n = len(truth)
    turned_index = [int(np.argmin(np.hypot(*(truth - (truth.mean(axis=0) * 2 - p)).T))) for p in truth]
    covs = np.tile(np.eye(2) * sigma**2, (n, 1, 1))
    pa = noisy(rng, truth, covs)
    perm = rng.permutation(n)  # row perm[i] of B is landmark i
    pb = np.empty_like(truth)
    pb[perm] = noisy(rng, transform_points(inverse(T), truth), covs)
    true_pairs = np.stack([np.arange(n), perm], axis=1)
    turned_pairs = np.stack([np.arange(n), perm[turned_index]], axis=1)
    return pa, covs, pb, covs.copy(), true_pairs, turned_pairs


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_heading_test_cuts_a_half_turned_grid_and_keeps_the_true_one(seed):
    rng = np.random.default_rng(70 + seed)
    T = np.array([5.0, -3.0, 0.7])
    pa, ca, pb, cb, true_pairs, turned_pairs = grid_scene(rng, T)
    loose = np.diag([20.0**2, 20.0**2, np.radians(5.0) ** 2])  # positions barely constrained
    prior = T + np.array([4.0, -6.0, np.radians(5.0)])  # 1σ in heading
    # the distance test alone cannot tell the half-turned pairing from the true one ...
    for pairs in (true_pairs, turned_pairs):
        n = len(pairs)
        assert pairwise_compatibility(pa, ca, pb, cb, pairs, 0.99).sum() >= 0.95 * n * (n - 1)
    # ... the heading test cuts every edge of the turned one and none of the true one (a
    # pairing with itself, the diagonal, is left to the distance test)
    args = (float(prior[2]), float(loose[2, 2]), 1 - 1e-6)
    n = len(true_pairs)
    assert heading_compatibility(pa, ca, pb, cb, turned_pairs, *args).sum() == n
    assert heading_compatibility(pa, ca, pb, cb, true_pairs, *args).sum() == n * n
    match, diag = match_maps(pa, ca, pb, cb, CCDAConfig(), prior=prior, prior_cov=loose)
    assert np.array_equal(match.pairs, true_pairs)
    assert abs(wrap_angle(float(match.transform[2] - T[2]))) < np.radians(1.0)


def test_heading_test_cuts_true_edges_at_its_stated_rate():
    """Over Monte Carlo scenes with the prior's heading drawn from its own distribution, the share
    of true edges cut at confidence 0.9 is close to 10 %: the direction variances are right."""
    rng = np.random.default_rng(90)
    heading_var = np.radians(2.0) ** 2
    cut, total = 0, 0
    for _ in range(200):  # the prior's error is common to a scene's edges: many scenes
        pa, ca, pb, cb, T, true_pairs = make_scene(rng, n=10, extent=20.0)
        heading = float(T[2] + rng.normal(0.0, np.sqrt(heading_var)))
        adj = heading_compatibility(pa, ca, pb, cb, true_pairs, heading, heading_var, 0.9)
        off_diagonal = ~np.eye(len(true_pairs), dtype=bool)
        cut += int((~adj & off_diagonal).sum())
        total += int(off_diagonal.sum())
    assert 0.08 < cut / total < 0.12


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_a_layout_repeated_under_a_wide_prior_is_ambiguous(seed):
    """Map A holds one random pattern of 8 landmarks twice, 12 m apart; map B sees the pattern
    once. Under a prior wider than the repeat both copies give a match of 8 pairings (7 when the
    99 % distance test cuts one of a copy's edges): CCDA has no ground to choose and rejects. With the second copy gone the same match is accepted, and
    with it shifted by 12 m again (a prior that covers only one copy) too."""
    rng = np.random.default_rng(300 + seed)
    pattern = spaced_points(rng, 8, 8.0)
    truth = np.concatenate([pattern, pattern + [12.0, 0.0]])
    T = np.array([3.0, -2.0, 0.4])
    covs = np.tile(np.eye(2) * 0.05**2, (len(truth), 1, 1))
    pa = noisy(rng, truth, covs)
    pb = noisy(rng, transform_points(inverse(T), pattern), covs[:8])
    wide = np.diag([15.0**2, 15.0**2, np.radians(3.0) ** 2])
    match, diag = match_maps(pa, covs, pb, covs[:8], CCDAConfig(), prior=T + [5.0, 0.0, 0.0], prior_cov=wide)
    assert match is None and diag["reason"] == REASON_AMBIGUOUS and diag["rival_size"] >= 7
    alone, diag = match_maps(pa[:8], covs[:8], pb, covs[:8], CCDAConfig(), prior=T + [5.0, 0.0, 0.0], prior_cov=wide)
    assert alone is not None and diag["rival_size"] == 0
    assert np.hypot(*(alone.transform[:2] - T[:2])) < 0.2
    narrow, _ = match_maps(pa, covs, pb, covs[:8], CCDAConfig(), prior=T, prior_cov=PRIOR_COV)
    assert narrow is not None and np.array_equal(narrow.pairs[:, 0], np.arange(8))
    unchecked, _ = match_maps(pa, covs, pb, covs[:8], CCDAConfig(ambiguity_margin=None), prior=T + [5.0, 0.0, 0.0],
                              prior_cov=wide)
    assert unchecked is not None  # without the test one copy is taken, whichever the search met first
