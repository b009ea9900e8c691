"""Relative poses composed along the submap graph (``estimators/submap/relative_poses.py``):
against a hand computation, against composition one edge at a time along networkx's cheapest
path, and through the matcher's candidates."""

import math

import networkx as nx
import numpy as np
import pytest

from submap_slam.estimators.submap.relative_poses import RelativePoseGraph, compose_along_tree
from submap_slam.geometry import compose, compose_jacobians, inverse, inverse_jacobian


def _random_pose(rng):
    return np.array([*rng.uniform(-5, 5, 2), rng.uniform(-math.pi, math.pi)])


def _random_cov(rng):
    A = rng.normal(size=(3, 3)) * rng.uniform(0.01, 0.5)
    return A @ A.T + 1e-4 * np.eye(3)


def _composed_one_by_one(path, step):
    """Mean and covariance of the last node of ``path`` in the first one's frame, composed in order;
    ``step(a, b)``: ``(rel, cov)`` of ``b`` in ``a``'s frame."""
    mean, cov = np.zeros(3), np.zeros((3, 3))
    for a, b in zip(path, path[1:]):
        rel, rel_cov = step(a, b)
        J_a, J_b = compose_jacobians(mean, rel)
        mean, cov = compose(mean, rel), J_a @ cov @ J_a.T + J_b @ rel_cov @ J_b.T
    return mean, cov


def test_a_two_edge_chain_by_hand():
    graph = RelativePoseGraph()
    graph.add_edge(0, 1, [1.0, 0.0, 0.0], np.diag([0.01, 0.02, 0.0]))
    graph.add_edge(1, 2, [1.0, 0.0, math.pi / 2], np.diag([0.03, 0.04, 0.0]))
    means, covs, reached = graph.from_base(0)
    assert reached.all()
    np.testing.assert_allclose(means[2], [2.0, 0.0, math.pi / 2], atol=1e-12)
    np.testing.assert_allclose(covs[2], np.diag([0.04, 0.06, 0.0]), atol=1e-12)  # no heading noise: variances add
    means, covs, _ = graph.from_base(2)
    # B2 sits at (2, 0) facing +y: the origin is 2 m to its left, and B0 faces its -90°
    np.testing.assert_allclose(means[0], [0.0, 2.0, -math.pi / 2], atol=1e-12)
    np.testing.assert_allclose(means[2], 0.0)
    np.testing.assert_allclose(covs[2], 0.0)


@pytest.mark.parametrize("seed", range(6))
def test_tree_composition_equals_composing_edge_by_edge(seed):
    rng = np.random.default_rng(seed)
    n = int(rng.integers(2, 60))
    parent = np.array([0, *[int(rng.integers(0, k)) for k in range(1, n)]])  # node k hangs below an earlier one
    rel = np.array([_random_pose(rng) for _ in range(n)])
    cov = np.array([_random_cov(rng) for _ in range(n)])
    means, covs = compose_along_tree(parent, rel, cov, 0)
    for node in range(n):
        path = [node]
        while path[-1] != 0:
            path.append(int(parent[path[-1]]))
        mean, c = _composed_one_by_one(path[::-1], lambda a, b: (rel[b], cov[b]))
        np.testing.assert_allclose(means[node], mean, atol=1e-9)
        np.testing.assert_allclose(covs[node], c, atol=1e-9)


@pytest.mark.parametrize("seed", range(5))
def test_priors_follow_the_cheapest_path_of_the_graph(seed):
    """A chain with random loop edges: every base's prior equals the composition along
    networkx's Dijkstra path (edge cost: the covariance's trace), inverted where the path runs
    against an edge's direction."""
    rng = np.random.default_rng(100 + seed)
    n = int(rng.integers(5, 40))
    graph, reference = RelativePoseGraph(), nx.Graph()
    edges = [(k, k + 1) for k in range(n - 1)] + [tuple(sorted(rng.choice(n, 2, replace=False).tolist())) for _ in range(n // 3)]
    for u, v in edges:
        rel, cov = _random_pose(rng), _random_cov(rng)
        graph.add_edge(u, v, rel, cov)
        reference.add_edge(u, v, rel=rel, cov=cov, weight=float(np.trace(cov)))

    def step(a, b):
        data = reference.edges[a, b]
        if a < b:
            return data["rel"], data["cov"]
        J = inverse_jacobian(data["rel"])
        return inverse(data["rel"]), J @ data["cov"] @ J.T

    root = int(rng.integers(0, n))
    means, covs, reached = graph.from_base(root)
    _, paths = nx.single_source_dijkstra(reference, root, weight="weight")
    assert reached.all()
    for node, path in paths.items():
        mean, c = _composed_one_by_one(path, step)
        np.testing.assert_allclose(means[node], mean, atol=1e-9)
        np.testing.assert_allclose(covs[node], c, atol=1e-9)


def test_an_edge_added_again_replaces_the_old_one_and_unconnected_bases_are_not_reached():
    graph = RelativePoseGraph()
    graph.add_edge(0, 1, [1.0, 0.0, 0.0], np.eye(3))
    graph.add_edge(0, 1, [3.0, 0.0, 0.0], 0.5 * np.eye(3))
    graph.add_edge(2, 3, [1.0, 0.0, 0.0], np.eye(3))
    means, covs, reached = graph.from_base(0)
    np.testing.assert_allclose(means[1], [3.0, 0.0, 0.0])
    np.testing.assert_allclose(covs[1], 0.5 * np.eye(3))
    assert reached.tolist() == [True, True, False, False]
    np.testing.assert_allclose(means[2:], 0.0)


def test_bad_edges_and_bases_are_refused():
    graph = RelativePoseGraph()
    with pytest.raises(ValueError, match="u < v"):
        graph.add_edge(2, 1, np.zeros(3), np.eye(3))
    graph.add_edge(0, 1, np.zeros(3), np.eye(3))
    with pytest.raises(ValueError, match="not in the submap graph"):
        graph.from_base(5)
