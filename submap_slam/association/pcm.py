"""Pairwise consistency of loop closures between submaps (PCM, Mangelson et al. 2018).

A loop closure that passed the local tests (CCDA's joint compatibility, the pose prior) can
still be wrong where two places look alike. Two closures ``a = (i → j)`` and ``b = (k → l)``
are *consistent* when the cycle they close with the submap chain,

    B_i --T_a--> B_j --chain--> B_l --T_b⁻¹--> B_k --chain--> B_i,

returns to where it started within its uncertainty (squared Mahalanobis distance of the cycle
error under a χ²₃ gate). Correct closures are mutually consistent, wrong ones agree neither with
them nor (except by chance) with each other, so the accepted closures are a maximum clique of the
consistency graph (networkx).

The chain between two submap bases is the dead-reckoned composition of the submaps' end poses;
:class:`SubmapChain` keeps prefix sums so that its relative pose and first-order covariance
between any two bases cost O(1), whatever the number of submaps in between.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import networkx as nx
import numpy as np

from .ccda import maximum_clique
from ..geometry import compose, compose_jacobians_many, inverse, inverse_jacobians_many, wrap_angle

__all__ = ["SubmapChain", "LoopClosureHypothesis", "PairwiseConsistency"]

_S = np.array([[0.0, -1.0], [1.0, 0.0]])  # rotation by +90°: S v is v's perpendicular


class SubmapChain:
    """Dead-reckoned submap bases ``D_0 … D_n`` (``D_0`` = origin) from the submaps' end poses.

    Submap ``s`` moves the robot by ``u_s`` (its end pose, in base ``s``'s frame) with covariance
    ``Σ_s`` (``[x, y, θ]``, that frame), independent across submaps. In the dead-reckoning frame,
    ``t_{s+1} = t_s + R(θ_s) u_xy`` and ``θ_{s+1} = θ_s + u_θ``, so an error ``δu_s`` moves base
    ``n > s`` by ``δθ_n = Σ δu_θ`` and ``δt_n = Σ [R(θ_s) δu_xy + S (t_n − t_{s+1}) δu_θ]``.
    The covariance over ``s ∈ [m, n)`` is a polynomial in ``t_n`` whose coefficients are sums over
    ``s``: they are kept as prefix sums.
    """

    def __init__(self) -> None:
        self._poses = [np.zeros(3)]
        zero2, zero22 = np.zeros(2), np.zeros((2, 2))
        # prefix sums of A = R Σ_xy Rᵀ, c = R Σ_xyθ, c t⁺ᵀ, v = Σ_θθ, v t⁺, v t⁺ t⁺ᵀ (t⁺ = t_{s+1})
        self._sums = [(zero22, zero2, zero22, 0.0, zero2, zero22)]

    def __len__(self) -> int:
        """Number of bases (submaps + 1)."""
        return len(self._poses)

    def append(self, end_pose: np.ndarray, end_cov: np.ndarray) -> None:
        """Add submap ``len(self) − 1``: its end pose ``(3,)`` in its base frame and covariance ``(3, 3)``."""
        pose = self._poses[-1]
        nxt = compose(pose, end_pose)
        c, s = np.cos(pose[2]), np.sin(pose[2])
        R = np.array([[c, -s], [s, c]])
        A = R @ end_cov[:2, :2] @ R.T
        cvec = R @ end_cov[:2, 2]
        v = float(end_cov[2, 2])
        t = nxt[:2]
        terms = (A, cvec, np.outer(cvec, t), v, v * t, v * np.outer(t, t))
        self._sums.append(tuple(acc + term for acc, term in zip(self._sums[-1], terms)))
        self._poses.append(nxt)

    def relative_many(self, m: np.ndarray, n: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """:meth:`relative` for pairs ``(m[k], n[k])`` ``(K,)`` at once: poses ``(K, 3)``, covariances ``(K, 3, 3)``."""
        m, n = np.asarray(m, dtype=np.int64), np.asarray(n, dtype=np.int64)
        swap = m > n
        lo, hi = np.where(swap, n, m), np.where(swap, m, n)
        lo_l, hi_l = lo.tolist(), hi.tolist()
        A, cv, ct, v, vt, vtt = (np.array([self._sums[k][f] for k in hi_l], dtype=float)
                                 - np.array([self._sums[k][f] for k in lo_l], dtype=float) for f in range(6))
        pm, pn = np.array([self._poses[k] for k in lo_l]), np.array([self._poses[k] for k in hi_l])
        t = pn[:, :2]
        lever = t[:, :, None] * cv[:, None, :] - np.swapaxes(ct, 1, 2)
        tt = t[:, :, None] * t[:, None, :]
        spread = v[:, None, None] * tt - t[:, :, None] * vt[:, None, :] - vt[:, :, None] * t[:, None, :] + vtt
        cov = np.empty((len(m), 3, 3))
        cov[:, :2, :2] = A + _S @ lever + np.swapaxes(lever, 1, 2) @ _S.T + _S @ spread @ _S.T
        cov[:, :2, 2] = cov[:, 2, :2] = cv + (_S @ (v[:, None] * t - vt)[:, :, None])[:, :, 0]
        cov[:, 2, 2] = v
        c, s = np.cos(pm[:, 2]), np.sin(pm[:, 2])
        rotate = np.zeros((len(m), 3, 3))
        rotate[:, 0, 0], rotate[:, 0, 1], rotate[:, 1, 0], rotate[:, 1, 1], rotate[:, 2, 2] = c, s, -s, c, 1.0
        pose = compose(inverse(pm), pn)
        cov = rotate @ cov @ np.swapaxes(rotate, 1, 2)
        if swap.any():  # the pose of base m in base n's frame: invert those
            J = inverse_jacobians_many(pose[swap])
            cov[swap] = J @ cov[swap] @ np.swapaxes(J, 1, 2)
            pose[swap] = inverse(pose[swap])
        return pose, cov

    def relative(self, m: int, n: int) -> tuple[np.ndarray, np.ndarray]:
        """Pose of base ``n`` in base ``m``'s frame ``(3,)`` and its covariance ``(3, 3)``, either order."""
        pose, cov = self.relative_many(np.array([m]), np.array([n]))
        return pose[0], cov[0]


@dataclass(frozen=True)
class LoopClosureHypothesis:
    """A loop closure proposed between submaps ``i < j``: the pose of base ``j`` in base ``i``'s
    frame ``(3,)`` and its covariance ``(3, 3)`` (``[x, y, θ]``, base ``i``'s frame)."""

    i: int
    j: int
    transform: np.ndarray
    cov: np.ndarray


def _compose_cov_many(a: np.ndarray, cov_a: np.ndarray, b: np.ndarray, cov_b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``a ⊕ b`` row by row for independent poses ``(K, 3)`` with covariances ``(K, 3, 3)``: the
    poses and their first-order covariances."""
    J_a, J_b = compose_jacobians_many(a, b)
    return compose(a, b), J_a @ cov_a @ np.swapaxes(J_a, 1, 2) + J_b @ cov_b @ np.swapaxes(J_b, 1, 2)


@dataclass
class PairwiseConsistency:
    """The consistency graph of the loop closures proposed so far, and the decision on each new one.

    A new closure is tested against the ``window`` closures proposed just before it (all of them
    would cost O(n) cycle tests per closure and an exponential clique search over a graph that
    grows with the map: a 300-landmark lattice world proposes 1326 closures), so the decision
    is exact within that window.

    Attributes:
        gate: squared Mahalanobis threshold of the cycle test (χ²₃ quantile).
        window: number of preceding closures each new one is compared with.
        hypotheses: every closure proposed, in order; node ``n`` of :attr:`graph` is ``hypotheses[n]``.
        graph: consistency graph (an edge joins two mutually consistent closures).
    """

    gate: float
    window: int = 30
    hypotheses: list[LoopClosureHypothesis] = field(default_factory=list)
    graph: nx.Graph = field(default_factory=nx.Graph)
    _links: list[np.ndarray] = field(default_factory=list, repr=False)  # per node: consistent with each preceding one in its window

    def cycle_distance(self, chain: SubmapChain, a: LoopClosureHypothesis, b: LoopClosureHypothesis) -> float:
        """Squared Mahalanobis distance of the cycle closed by ``a`` and ``b`` with the chain. The two
        chain segments are treated as independent (conservative where they overlap)."""
        return float(self.cycle_distances(chain, a, [b])[0])

    def cycle_distances(self, chain: SubmapChain, a: LoopClosureHypothesis,
                        others: list[LoopClosureHypothesis]) -> np.ndarray:
        """:meth:`cycle_distance` of ``a`` with each of ``others`` ``(K,)``, in batched arrays."""
        K = len(others)
        if K == 0:
            return np.zeros(0)
        bi, bj = np.array([b.i for b in others]), np.array([b.j for b in others])
        bt = np.array([b.transform for b in others], dtype=float)
        bc = np.array([b.cov for b in others], dtype=float)
        J = inverse_jacobians_many(bt)
        inv_pose, inv_cov = inverse(bt), J @ bc @ np.swapaxes(J, 1, 2)
        pose = np.broadcast_to(np.asarray(a.transform, dtype=float), (K, 3)).copy()
        cov = np.broadcast_to(np.asarray(a.cov, dtype=float), (K, 3, 3)).copy()
        for step in (chain.relative_many(np.full(K, a.j), bj), (inv_pose, inv_cov), chain.relative_many(bi, np.full(K, a.i))):
            pose, cov = _compose_cov_many(pose, cov, *step)
        error = pose.copy()
        error[:, 2] = wrap_angle(error[:, 2])
        return np.einsum("ki,ki->k", error, np.linalg.solve(cov, error[:, :, None])[:, :, 0])

    def propose(self, chain: SubmapChain, hypothesis: LoopClosureHypothesis) -> bool:
        """Add a closure; ``True`` if it *extends* a maximum clique of mutually consistent
        closures among the :attr:`window` preceding ones (the clique of its consistent
        neighbours is as large as the largest clique without it).

        So a wrong closure among correct ones is rejected, also when it contradicts only one of
        them: a long, loose chain makes a wrong closure consistent with most correct ones, and
        a tie between "the correct set" and "the correct set minus one, plus the new closure"
        must go to the set already fused. Earlier decisions stand (what was accepted has been
        fused): a wrong closure proposed before any correct one is accepted, and the correct
        ones that follow are accepted once they outnumber it.
        """
        node = len(self.hypotheses)
        lo = max(0, node - self.window)
        self.hypotheses.append(hypothesis)
        self.graph.add_node(node)
        links = self.cycle_distances(chain, hypothesis, self.hypotheses[lo:node]) <= self.gate
        self._links.append(links)
        self.graph.add_edges_from((node, lo + k) for k in np.flatnonzero(links).tolist())
        adjacency = self._adjacency(lo, node)
        neighbours = np.flatnonzero(links)
        return _clique_number(adjacency[np.ix_(neighbours, neighbours)]) >= _clique_number(adjacency)

    def _adjacency(self, lo: int, hi: int) -> np.ndarray:
        """``(hi − lo, hi − lo)`` boolean adjacency of the consistency graph among nodes ``lo..hi−1``."""
        adjacency = np.zeros((hi - lo, hi - lo), dtype=bool)
        for node in range(lo, hi):
            links = self._links[node]  # with nodes node − len(links) .. node − 1
            first = max(node - len(links), lo)
            adjacency[node - lo, first - lo:node - lo] = links[first - (node - len(links)):]
        return adjacency | adjacency.T


def _clique_number(adjacency: np.ndarray) -> int:
    """Size of a maximum clique of the graph of boolean adjacency ``(n, n)`` (exact: CCDA's
    search, whose greedy bound and forced members leave little to branch on, since correct
    closures are almost all mutually consistent)."""
    n = len(adjacency)
    if n == 0 or np.count_nonzero(adjacency) == n * (n - 1):
        return n
    clique, _ = maximum_clique(adjacency, min_size=1)
    return len(clique)
