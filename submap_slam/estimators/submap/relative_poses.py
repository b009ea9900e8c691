"""Relative poses of every base in one base's frame, composed along the submap graph.

The loop-closure candidates of a new submap are the old submaps whose footprints may overlap
its own within the uncertainty of their relative pose. That pose is composed along the cheapest
path of the *submap graph* (nodes: bases; edges: each submap's end pose and each accepted loop
closure, a relative pose with its covariance; edge cost: the covariance's trace), so it is
needed for every base each time a submap closes. Composed one node at a time in Python that was
the bulk of a long run without ids (41 % of the 35,000-step world's time, quadratic in the run);
here the shortest-path tree comes from SciPy's compiled Dijkstra and the composition from
*pointer jumping* over the tree: each round composes every node's pose in its current
ancestor's frame with its ancestor's, all nodes at once, so ``⌈log₂ depth⌉`` array operations
replace one Python step per node. First-order propagation through ``⊕`` is exact under
regrouping (the chain rule of one function), so the covariances are those of the path
composed in order, to rounding.
"""

from __future__ import annotations

import numpy as np
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import dijkstra

from ...geometry import compose, compose_jacobians_many, inverse, inverse_jacobians_many

__all__ = ["RelativePoseGraph", "compose_along_tree"]


class RelativePoseGraph:
    """The submap graph's edges as arrays, for :meth:`from_base`.

    An edge ``(u, v)``, ``u < v``, holds ``B_v`` in ``B_u``'s frame ``(3,)`` with its covariance
    ``(3, 3)``; adding an edge between the same two bases again replaces it (as in a networkx
    ``Graph``).
    """

    def __init__(self) -> None:
        self._index: dict[tuple[int, int], int] = {}
        self._ends = np.zeros((16, 2), dtype=np.int64)  # rows 0 … num_edges − 1 in use (capacity doubles)
        self._rel = np.zeros((16, 3))
        self._cov = np.zeros((16, 3, 3))
        self.num_edges = 0
        self.num_nodes = 1

    def add_edge(self, u: int, v: int, rel: np.ndarray, cov: np.ndarray) -> None:
        """Edge between bases ``u < v``: ``rel`` ``(3,)`` is ``B_v`` in ``B_u``'s frame, ``cov`` ``(3, 3)``."""
        if not 0 <= u < v:
            raise ValueError(f"an edge of the submap graph joins bases u < v, got ({u}, {v})")
        n = self._index.setdefault((u, v), self.num_edges)
        if n == self.num_edges:
            if n == len(self._ends):
                self._ends, self._rel, self._cov = (np.concatenate([a, np.zeros_like(a)]) for a in (self._ends, self._rel, self._cov))
            self.num_edges += 1
        self._ends[n] = u, v
        self._rel[n] = np.reshape(rel, 3)
        self._cov[n] = np.reshape(cov, (3, 3))
        self.num_nodes = max(self.num_nodes, v + 1)

    def from_base(self, root: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Every base's pose in base ``root``'s frame, composed along the cheapest path.

        Returns:
            ``means (n, 3)``, ``covs (n, 3, 3)`` and ``reached (n,)`` bool for the ``n`` bases
            ``0 … n − 1`` (``root`` at the origin with zero covariance; a base not connected to
            ``root`` is not reached, its rows zero).
        """
        n = self.num_nodes
        if not 0 <= root < n:
            raise ValueError(f"base {root} is not in the submap graph (bases 0..{n - 1})")
        m = self.num_edges
        ends, rel, cov = self._ends[:m], self._rel[:m], self._cov[:m]
        means, covs, reached = np.zeros((n, 3)), np.zeros((n, 3, 3)), np.zeros(n, dtype=bool)
        reached[root] = True
        if len(ends) == 0:
            return means, covs, reached
        adjacency = csr_matrix((np.trace(cov, axis1=1, axis2=2), (ends[:, 0], ends[:, 1])), shape=(n, n))
        _, predecessor = dijkstra(adjacency, directed=False, indices=root, return_predecessors=True)
        nodes = np.flatnonzero(predecessor >= 0)
        parent = predecessor[nodes].astype(np.int64)
        keys = ends[:, 0] * n + ends[:, 1]  # the tree's edges looked up by their (low, high) ends
        order = np.argsort(keys)
        wanted = np.minimum(parent, nodes) * n + np.maximum(parent, nodes)
        edges = order[np.searchsorted(keys[order], wanted)]
        step, step_cov = rel[edges], cov[edges]
        backwards = parent > nodes  # the edge is stored as the parent's pose in the node's frame
        if backwards.any():
            J = inverse_jacobians_many(step[backwards])
            step[backwards] = inverse(step[backwards])
            step_cov[backwards] = J @ step_cov[backwards] @ J.transpose(0, 2, 1)
        tree_parent = np.full(n, root, dtype=np.int64)
        tree_parent[nodes] = parent
        tree_rel, tree_cov = np.zeros((n, 3)), np.zeros((n, 3, 3))
        tree_rel[nodes], tree_cov[nodes] = step, step_cov
        reached[nodes] = True
        means, covs = compose_along_tree(tree_parent, tree_rel, tree_cov, root)
        means[~reached], covs[~reached] = 0.0, 0.0
        return means, covs, reached


def compose_along_tree(parent: np.ndarray, rel: np.ndarray, rel_cov: np.ndarray, root: int) -> tuple[np.ndarray, np.ndarray]:
    """Each node's pose in the root's frame, for a tree given by ``parent`` ``(n,)`` (the root's
    entry is ignored), ``rel`` ``(n, 3)`` the node's pose in its parent's frame and ``rel_cov`` ``(n, 3, 3)`` its
    covariance (independent edges). Returns ``means (n, 3)`` and first-order ``covs (n, 3, 3)``.

    Pointer jumping: node ``k`` holds its pose in ancestor ``a(k)``'s frame; each round
    replaces it with ``T_{a(k)} ⊕ T_k`` (in ``a(a(k))``'s frame) for every node at once."""
    ancestor = np.array(parent, dtype=np.int64)
    ancestor[root] = root
    means, covs = np.array(rel, dtype=float), np.array(rel_cov, dtype=float)
    means[root], covs[root] = 0.0, 0.0
    for _ in range(len(ancestor)):
        active = np.flatnonzero(ancestor != root)
        if len(active) == 0:
            break
        above = ancestor[active]
        J_a, J_b = compose_jacobians_many(means[above], means[active])
        new_means = compose(means[above], means[active])
        new_covs = J_a @ covs[above] @ J_a.transpose(0, 2, 1) + J_b @ covs[active] @ J_b.transpose(0, 2, 1)
        means[active], covs[active] = new_means, new_covs
        ancestor[active] = ancestor[above]
    else:
        raise ValueError("parent does not describe a tree rooted at root (a cycle)")
    return means, covs
