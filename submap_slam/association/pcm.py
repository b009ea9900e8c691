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

from ..geometry import compose, compose_jacobians, inverse, inverse_jacobian, wrap_angle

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

    def relative(self, m: int, n: int) -> tuple[np.ndarray, np.ndarray]:
        """Pose of base ``n`` in base ``m``'s frame ``(3,)`` and its covariance ``(3, 3)``, either order."""
        if m > n:
            pose, cov = self.relative(n, m)
            J = inverse_jacobian(pose)
            return inverse(pose), J @ cov @ J.T
        pm, pn = self._poses[m], self._poses[n]
        A, cv, ct, v, vt, vtt = (hi - lo for hi, lo in zip(self._sums[n], self._sums[m]))
        t = pn[:2]
        lever = np.outer(t, cv) - ct.T  # Σ (t_n − t_{s+1}) c_sᵀ
        spread = v * np.outer(t, t) - np.outer(t, vt) - np.outer(vt, t) + vtt  # Σ v_s (t_n − t_{s+1})(…)ᵀ
        cov = np.empty((3, 3))
        cov[:2, :2] = A + _S @ lever + lever.T @ _S.T + _S @ spread @ _S.T
        cov[:2, 2] = cov[2, :2] = cv + _S @ (v * t - vt)
        cov[2, 2] = v
        c, s = np.cos(pm[2]), np.sin(pm[2])
        rotate = np.array([[c, s, 0.0], [-s, c, 0.0], [0.0, 0.0, 1.0]])  # world-aligned → base m's frame
        return compose(inverse(pm), pn), rotate @ cov @ rotate.T


@dataclass(frozen=True)
class LoopClosureHypothesis:
    """A loop closure proposed between submaps ``i < j``: the pose of base ``j`` in base ``i``'s
    frame ``(3,)`` and its covariance ``(3, 3)`` (``[x, y, θ]``, base ``i``'s frame)."""

    i: int
    j: int
    transform: np.ndarray
    cov: np.ndarray


def _compose_cov(a: np.ndarray, cov_a: np.ndarray, b: np.ndarray, cov_b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    J_a, J_b = compose_jacobians(a, b)
    return compose(a, b), J_a @ cov_a @ J_a.T + J_b @ cov_b @ J_b.T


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

    def cycle_distance(self, chain: SubmapChain, a: LoopClosureHypothesis, b: LoopClosureHypothesis) -> float:
        """Squared Mahalanobis distance of the cycle closed by ``a`` and ``b`` with the chain. The two
        chain segments are treated as independent (conservative where they overlap)."""
        pose, cov = a.transform, a.cov
        for step in (chain.relative(a.j, b.j), self._inverse(b), chain.relative(b.i, a.i)):
            pose, cov = _compose_cov(pose, cov, *step)
        error = pose.copy()
        error[2] = wrap_angle(error[2])
        return float(error @ np.linalg.solve(cov, error))

    @staticmethod
    def _inverse(h: LoopClosureHypothesis) -> tuple[np.ndarray, np.ndarray]:
        J = inverse_jacobian(h.transform)
        return inverse(h.transform), J @ h.cov @ J.T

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
        recent = list(range(max(0, node - self.window), node))
        self.hypotheses.append(hypothesis)
        self.graph.add_node(node)
        for other in recent:
            if self.cycle_distance(chain, hypothesis, self.hypotheses[other]) <= self.gate:
                self.graph.add_edge(node, other)
        return _clique_number(self.graph, list(self.graph.neighbors(node))) >= _clique_number(self.graph, recent)


def _clique_number(graph: nx.Graph, nodes: list[int]) -> int:
    """Size of a maximum clique among ``nodes``. Correct closures are almost all mutually
    consistent, so most nodes are adjacent to all the others: they belong to every maximum
    clique, and the exact (exponential) search runs only over the few that are not."""
    sub = graph.subgraph(nodes)
    rest = [n for n in nodes if sub.degree(n) < len(nodes) - 1]
    if not rest:
        return len(nodes)
    clique, _ = nx.max_weight_clique(sub.subgraph(rest), weight=None)
    return len(nodes) - len(rest) + len(clique)
