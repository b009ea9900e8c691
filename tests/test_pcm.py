"""Pairwise consistency of loop closures: the chain's prefix-sum covariance and the clique decision."""

import numpy as np
import pytest
from scipy.stats import chi2

from submap_slam.association.pcm import LoopClosureHypothesis, PairwiseConsistency, SubmapChain
from submap_slam.geometry import compose, compose_jacobians, inverse


def _random_chain(rng, n):
    moves = np.column_stack([rng.uniform(5, 15, n), rng.uniform(-3, 3, n), rng.uniform(-0.6, 0.6, n)])
    covs = []
    for _ in range(n):
        L = rng.normal(0, 0.1, (3, 3))
        covs.append(L @ L.T + np.diag([0.01, 0.01, 1e-3]))
    return moves, np.array(covs)


def _composed(moves, covs, m, n):
    """Pose of base n in base m's frame by composing the increments one by one (first order)."""
    pose, cov = np.zeros(3), np.zeros((3, 3))
    for s in range(m, n):
        J_a, J_b = compose_jacobians(pose, moves[s])
        pose, cov = compose(pose, moves[s]), J_a @ cov @ J_a.T + J_b @ covs[s] @ J_b.T
    return pose, cov


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_chain_relative_pose_and_covariance_match_sequential_composition(seed):
    rng = np.random.default_rng(seed)
    moves, covs = _random_chain(rng, 30)
    chain = SubmapChain()
    for u, c in zip(moves, covs):
        chain.append(u, c)
    assert len(chain) == 31
    for m, n in [(0, 30), (3, 17), (12, 13), (20, 29)]:
        pose, cov = chain.relative(m, n)
        expected_pose, expected_cov = _composed(moves, covs, m, n)
        np.testing.assert_allclose(pose, expected_pose, atol=1e-9)
        np.testing.assert_allclose(cov, expected_cov, rtol=1e-8, atol=1e-10)
        back, back_cov = chain.relative(n, m)
        np.testing.assert_allclose(compose(pose, back), np.zeros(3), atol=1e-9)
        assert np.all(np.linalg.eigvalsh(back_cov) > 0)


def _world(seed, n=40, sigma_heading=0.002):
    """A chain whose true increments are perturbed by their covariance; true closures measured
    with noise from their covariance, against the dead-reckoned (noisy) chain."""
    rng = np.random.default_rng(seed)
    moves, _ = _random_chain(rng, n)
    covs = np.tile(np.diag([0.1, 0.1, sigma_heading]) ** 2, (n, 1, 1))  # 20 links: ~1.5 m across a loop
    noisy = np.array([rng.multivariate_normal(u, c) for u, c in zip(moves, covs)])
    chain = SubmapChain()
    for u, c in zip(noisy, covs):
        chain.append(u, c)
    truth = [np.zeros(3)]
    for u in moves:
        truth.append(compose(truth[-1], u))
    return rng, chain, truth


def _closure(rng, truth, i, j, world_shift=np.zeros(2)):
    """Measured pose of base j in base i's frame; a wrong (aliased) closure places base j
    ``world_shift`` away from where it truly is."""
    cov = np.diag([0.05, 0.05, 0.002]) ** 2
    believed_j = truth[j] + np.array([*world_shift, 0.0])
    return LoopClosureHypothesis(i, j, rng.multivariate_normal(compose(inverse(truth[i]), believed_j), cov), cov)


def test_correct_closures_are_accepted_and_a_wrong_one_rejected():
    rng, chain, truth = _world(0)
    pcm = PairwiseConsistency(chi2.ppf(0.999, 3))
    pairs = [(0, 20), (2, 22), (5, 25), (8, 30), (10, 35)]
    decisions = [pcm.propose(chain, _closure(rng, truth, i, j)) for i, j in pairs]
    assert all(decisions)
    wrong = _closure(rng, truth, 4, 24, world_shift=np.array([6.0, 0.0]))  # an aliased place 6 m away
    assert not pcm.propose(chain, wrong)
    assert pcm.propose(chain, _closure(rng, truth, 12, 38))
    assert set(pcm.graph.neighbors(6)) == {0, 1, 2, 3, 4}  # the last one agrees with every correct one


def test_two_consistent_wrong_closures_lose_to_three_correct_ones():
    rng, chain, truth = _world(1)
    pcm = PairwiseConsistency(chi2.ppf(0.999, 3))
    shift = np.array([0.0, 8.0])  # a repeated place 8 m away
    assert pcm.propose(chain, _closure(rng, truth, 1, 21, shift))  # first: nothing to contradict it
    assert pcm.propose(chain, _closure(rng, truth, 2, 22, shift))  # consistent with the first
    assert not pcm.propose(chain, _closure(rng, truth, 5, 25))  # 1 correct < 2 wrong
    assert not pcm.propose(chain, _closure(rng, truth, 7, 27))  # {correct, correct} only ties the wrong pair
    assert pcm.propose(chain, _closure(rng, truth, 9, 31))  # three correct outnumber it
    assert pcm.propose(chain, _closure(rng, truth, 11, 33))
    assert not pcm.graph.has_edge(0, 2) and pcm.graph.has_edge(0, 1) and pcm.graph.has_edge(2, 4)


def test_a_wrong_closure_contradicting_one_accepted_closure_is_rejected():
    """Two closures into one submap, from two neighbouring older submaps: the second is wrong by an
    aliased 12 m. Through the long chain it agrees with the older correct closures; it contradicts
    only the first closure into the same submap — a tie of clique sizes, which goes to the fused set."""
    rng, chain, truth = _world(3, sigma_heading=0.03)  # 26 links: ±9° of heading
    pcm = PairwiseConsistency(chi2.ppf(0.999, 3))
    for i, j in [(0, 12), (1, 13), (2, 14)]:
        assert pcm.propose(chain, _closure(rng, truth, i, j))
    assert pcm.propose(chain, _closure(rng, truth, 4, 38))
    wrong = _closure(rng, truth, 5, 38, world_shift=np.array([12.0, 0.0]))
    assert not pcm.propose(chain, wrong)
    assert not pcm.graph.has_edge(4, 3)  # it contradicts the closure into the same submap ...
    assert len(list(pcm.graph.neighbors(4))) >= 1  # ... and agrees with an older one through the chain
    assert pcm.propose(chain, _closure(rng, truth, 6, 39))


def test_only_the_window_of_preceding_closures_is_compared():
    rng, chain, truth = _world(2)
    pcm = PairwiseConsistency(chi2.ppf(0.999, 3), window=3)
    for i in range(6):
        pcm.propose(chain, _closure(rng, truth, i, 20 + i))
    assert set(pcm.graph.neighbors(5)) == {2, 3, 4}


@pytest.mark.parametrize("seed", range(5))
@pytest.mark.parametrize("density", [0.3, 0.7, None])
def test_clique_number_equals_networkx(seed, density):
    """Random graphs of 25 nodes, and nearly complete ones (``None``: 12 edges removed)."""
    import networkx as nx

    from submap_slam.association.pcm import _clique_number

    rng = np.random.default_rng(seed)
    if density is None:
        graph = nx.complete_graph(25)
        graph.remove_edges_from([tuple(e) for e in rng.integers(0, 25, (12, 2)) if e[0] != e[1]])
    else:
        graph = nx.gnp_random_graph(25, density, seed=seed)
    nodes = list(range(3, 25))
    expected, _ = nx.max_weight_clique(graph.subgraph(nodes), weight=None)
    assert _clique_number(nx.to_numpy_array(graph, nodelist=nodes).astype(bool)) == len(expected)
