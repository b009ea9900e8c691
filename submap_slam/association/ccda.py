"""Combined constraint data association (CCDA, Bailey) between two landmark maps.

Used for loop closure between submaps (with a relative-pose prior) and for map merging with no
prior at all (kidnapped robot, multi-robot). See DESIGN.md, "Matching between submaps".

Pipeline of :func:`match_maps`:

1. **Unary tests** select the candidate pairings ``(a, b)`` (the graph's nodes): a Mahalanobis
   gate of ``p_a − T(q_b)`` when a prior ``T`` of B's frame in A's frame is given, an attribute
   gate (e.g. tree diameter) when attributes are given; with neither, every pairing passes.
2. **Bound**: if more than ``max_candidates`` pairings pass, keep those whose local
   neighbourhoods agree best (rotation-invariant descriptor: distances to the nearest neighbours,
   :func:`neighbourhood_scores`). Maps of submap size (up to 64 × 64 landmarks with the default
   bound) are never cut: every pairing stays a node and the clique search is exact.
3. **Edges** (vectorised, :func:`pairwise_compatibility`): ``(a1, b1) — (a2, b2)`` with
   ``a1 ≠ a2``, ``b1 ≠ b2`` when ``| |p_a1 − p_a2| − |q_b1 − q_b2| | ≤ sqrt(χ²₁(confidence))·σ_Δ``,
   ``σ_Δ² = uᵀ(Σ_a1 + Σ_a2)u + vᵀ(Σ_b1 + Σ_b2)v`` (``u``, ``v`` unit vectors along the two
   segments; the landmarks of one map are taken as independent — ``(N, 2, 2)`` marginals carry
   no cross-covariances).
4. **Significance** (only with neither prior nor attributes): among the Na·Nb unconstrained
   pairings, unrelated maps hold chance matches whose size grows with map size and density
   (8–9 pairings for two 60-landmark maps on 40 × 40 m at 0.1 m), so the minimum size is raised to
   the smallest match that would be expected less than ``max_false_alarms`` times by chance
   (:func:`significant_size`, an a-contrario bound).
5. **Maximum clique**, exact (:func:`maximum_clique`): a greedy clique gives a lower bound ``L``;
   with ``k = max(L, minimum size)``, nodes of degree ``< k − 1`` and edges in fewer than
   ``k − 2`` triangles cannot be in a clique of ``k`` or more and are removed repeatedly (k-core /
   k-truss pruning, with numpy bitsets); two safe reductions then fix most members, and
   :func:`networkx.max_weight_clique` searches the rest. Without a prior the raw graph has
   thousands of nodes and ~10⁵ chance edges, but almost none of those edges lie in as many
   triangles as the edges of the true clique, so the search is left with little beyond it.
6. **Acceptance**: at least the minimum size; not a mirror image (signed areas of matched
   triangles must agree in sign, :func:`mirror_votes`); a weighted least-squares SE(2) fit
   (:func:`fit_se2`); completion with unmatched pairings individually compatible with the fit
   and unambiguous (the 99 % edge test drops about 1 % of the true edges, and the clique loses a
   member for each); a joint-compatibility χ² test, dropping the worst pairing and refitting
   while enough remain.
7. **Uniqueness**: no rival match about as large (``ambiguity_margin``) among the pairings the
   accepted transform does not explain: between two equal matches of a repeated layout, the
   maximum-clique criterion has no choice to make.

Frames: ``transform`` is the pose of B's frame in A's frame, ``p_a ≈ transform_points(transform,
q_b)``; it is estimated from the landmarks alone (the prior only gates), so it can enter a pose
graph as a factor independent of the prior that came from that graph.

Why one module of this size: the steps of CCDA (candidates, pairwise compatibility, the
maximum clique, the SE(2) fit, the mirror test, completion, the significance of a clique) are
one algorithm whose parts share their conventions and are read together.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from itertools import combinations

import networkx as nx
import numpy as np
from pydantic import BaseModel, ConfigDict, Field
from scipy.spatial import ConvexHull, QhullError
from scipy.stats import binom

from ..geometry import align_se2, point_transform_jacobians, rotation, transform_points, wrap_angle
from .base import chi2_gate

__all__ = [
    "CCDAConfig",
    "MapMatch",
    "match_maps",
    "unary_candidates",
    "neighbourhood_scores",
    "pairwise_compatibility",
    "heading_compatibility",
    "maximum_clique",
    "mirror_votes",
    "fit_se2",
    "false_alarms",
    "significant_size",
    "REASON_TOO_FEW",
    "REASON_MIRROR",
    "REASON_JOINT",
    "REASON_DEGENERATE",
    "REASON_AMBIGUOUS",
]

REASON_TOO_FEW = "too few consistent pairings"
REASON_MIRROR = "mirror image"
REASON_JOINT = "joint compatibility"
REASON_DEGENERATE = "degenerate geometry"
REASON_AMBIGUOUS = "ambiguous (another consistent match)"

_CHUNK_ELEMENTS = 1 << 21  # elements per block of the vectorised tables (bounds temporary memory)


class CCDAConfig(BaseModel):
    """Settings of :func:`match_maps`.

    Attributes:
        confidence: χ² confidence of the unary attribute test (χ²_k) and of the pairwise
            distance test (χ²₁, i.e. ``|Δ| ≤ 2.576 σ_Δ`` at 0.99).
        prior_confidence: χ²₂ confidence of the unary position gate with a prior. Looser than
            ``confidence`` on purpose: the prior's error is common to every pairing, so a 99 %
            gate does not lose 1 % of the true pairings at random — it loses most of them at
            once whenever the prior is about 3σ off (3 % of loop closures with a consistent
            prior covariance, more with the usual over-confident one), and the clique that is
            left is then a chance one. A looser gate costs only a few more nodes; the pairwise
            tests do not depend on the prior.
        heading_confidence: χ²₁ confidence of the pairwise heading test with a prior (``None``:
            no test). Two pairings ``(a1, b1)``, ``(a2, b2)`` of one hypothesis see the segment
            ``a1 → a2`` of map A and ``b1 → b2`` of map B turned by the relative heading, so the
            difference of the two segments' directions must agree with the prior's heading:
            ``wrap(φ_A − φ_B − θ)² ≤ χ²₁·(σ_θ² + σ_φA² + σ_φB²)``, ``σ_φ² = wᵀ(Σ_1 + Σ_2)w / d²``
            (``w`` the unit normal of a segment of length ``d``). The distance test alone
            admits a clique turned far from the prior (a grid, a row of beacons seen from the
            other side) that can outnumber the true one; this test keeps it out of the graph.
            Its confidence is that of the loop closure's prior-agreement test
            (``LoopClosureConfig.prior_agreement_confidence``): a clique this test cuts
            would be rejected there.
        min_clique: minimum number of pairings to accept a hypothesis, for the maximum clique
            and for the final pairing after joint-compatibility drops. With a prior (or
            attributes) the nodes are few and 4 suffices; without, see the next two fields.
        min_clique_no_prior: floor used instead of ``min_clique`` when neither a prior nor
            attributes constrain the nodes (``None``: ``min_clique``).
        max_false_alarms: significance required when neither a prior nor attributes constrain
            the nodes (``None``: no test). The minimum size is raised to the smallest ``m``
            whose expected number of chance matches of ``m`` or more pairings,
            :func:`false_alarms`, is at most this. Chance matches grow with map size and
            density, so no fixed ``min_clique`` is safe: two unrelated 60-landmark maps on
            40 × 40 m with 0.1 m noise hold chance matches of 8–9 consistent pairings (and the
            test asks for 14 there); two 30-landmark maps hold 4–6.
        max_candidates: bound on the number of correspondence-graph nodes. When more pairings
            pass the unary tests, only the best by neighbourhood agreement are kept (per landmark
            of A its ``max_candidates // Na`` best partners, then the overall best); this cut is
            a heuristic, so the default (4096) keeps all pairings of two 64-landmark maps — the
            size of a submap — and the search exact there. The pairwise table costs O(n²) in
            time (about 0.1 s at n = 4096) and n² bytes of memory.
        joint_confidence: confidence of the final joint-compatibility test. The stacked
            residuals ``r_k = p_a − T̂(q_b)`` at the fitted ``T̂``, with their block-diagonal
            covariances ``S_k = Σ_a + R Σ_b Rᵀ``, must satisfy
            ``Σ r_kᵀ S_k⁻¹ r_k ≤ χ²_{2m−3}(joint_confidence)`` (m pairings). The fit's own
            uncertainty is not added: ``T̂`` is estimated from these same residuals, which makes
            them smaller, not larger (their covariance is ``S − J P Jᵀ``); the correct account
            of it is the loss of 3 degrees of freedom (χ²(2m) would be lenient, ``S + J P Jᵀ``
            doubly so). On consistent scenes the statistic averages 0.96–0.99 per dof.
        completion_confidence: χ²₂ confidence of the gate that adds, after the first fit, the
            pairings of unmatched landmarks individually compatible with the fitted transform
            (its uncertainty included) that the clique missed; only unambiguous ones (the single
            candidate of their ``a`` and of their ``b``). ``None`` disables completion (the
            result is then the clique minus joint-test drops). The prior gate does not apply
            (the fit is far tighter); the attribute gate does, at this confidence.
        descriptor_neighbours: nearest neighbours per landmark in the neighbourhood descriptor
            that ranks pairings when ``max_candidates`` cuts.
        greedy_seeds: number of highest-degree nodes from which a greedy clique is grown; the
            largest gives the lower bound of the exact pruning (more seeds: tighter bound).
        max_clique_branches: branches the exact clique search may expand; past it the search
            stops at the largest clique found so far (a clique, so still a consistent set of
            pairings, but perhaps not the largest) and the diagnostics say ``clique_exact =
            False``. The search is exponential in the worst case: a dense correspondence graph
            (hundreds of landmarks under a loose prior) could otherwise run for hours.
        max_iterations: Gauss–Newton iterations of the SE(2) fit.
        ambiguity_margin: a match is accepted only if it is unique: no rival match with at
            least ``ambiguity_margin`` fewer pairings, among the pairings the accepted transform
            does not explain, passes the same tests (clique, mirror, joint compatibility). A
            repeated layout seen under a prior wider than its spacing offers several matches,
            and the largest is then a toss-up (I-SLSJF 8240, a 3 m lattice of beacons: submaps 0
            and 99 matched on 8 pairings at χ² 2.3 for 13 dof one lattice step, 4.2 m, from the
            true relative pose, whose own overlap is 3 landmarks, with a rival of 8; submaps 1
            and 100 on 7, the true overlap 6). The margin 1 is the noise of a clique's size: the
            pairwise test at ``confidence`` cuts each true edge with probability
            ``1 − confidence``, so a true clique of ``m`` loses a member with probability
            ``1 − confidence^(m(m−1)/2)`` (25 % at m = 8). ``0``: only a rival as large; ``None``:
            no test.
    """

    model_config = ConfigDict(extra="forbid")

    confidence: float = Field(0.99, gt=0.0, lt=1.0)
    prior_confidence: float = Field(0.9999, gt=0.0, lt=1.0)
    heading_confidence: float | None = Field(1 - 1e-6, gt=0.0, lt=1.0)
    min_clique: int = Field(4, ge=2)
    min_clique_no_prior: int | None = Field(8, ge=2)
    max_false_alarms: float | None = Field(0.01, gt=0.0)
    max_candidates: int = Field(4096, ge=2)
    joint_confidence: float = Field(0.99, gt=0.0, lt=1.0)
    completion_confidence: float | None = Field(0.9999, gt=0.0, lt=1.0)
    descriptor_neighbours: int = Field(8, ge=1)
    greedy_seeds: int = Field(16, ge=1)
    max_clique_branches: int = Field(100_000, ge=1)
    max_iterations: int = Field(20, ge=1)
    ambiguity_margin: int | None = Field(1, ge=0)


@dataclass(frozen=True, eq=False)
class MapMatch:
    """An accepted correspondence between map A and map B.

    Attributes:
        pairs: ``(m, 2)`` int, rows ``(index in map A, index in map B)``, sorted by A's index.
        transform: ``(3,)`` pose ``[x, y, θ]`` of B's frame in A's frame:
            ``p_a ≈ geometry.transform_points(transform, q_b)``; from the landmarks only.
        covariance: ``(3, 3)`` covariance of the three numbers of ``transform`` (inverse
            information of the weighted least-squares fit; translation in A's frame).
        chi2: joint-compatibility statistic of ``pairs`` at ``transform``
            (``Σ r_kᵀ S_k⁻¹ r_k``, ``S_k = Σ_a + R Σ_b Rᵀ``), χ²(2m − 3) under the hypothesis.
        clique_size: size of the maximum clique of the correspondence graph (before completion
            and joint-compatibility drops, so it may differ from ``len(pairs)``).
    """

    pairs: np.ndarray
    transform: np.ndarray
    covariance: np.ndarray
    chi2: float
    clique_size: int


# ----------------------------------------------------------------------------- small helpers


def _inv2(S: np.ndarray) -> np.ndarray:
    """Inverses of a stack ``(..., 2, 2)`` of symmetric positive-definite matrices."""
    det = S[..., 0, 0] * S[..., 1, 1] - S[..., 0, 1] * S[..., 1, 0]
    out = np.empty_like(S)
    out[..., 0, 0] = S[..., 1, 1] / det
    out[..., 1, 1] = S[..., 0, 0] / det
    out[..., 0, 1] = -S[..., 0, 1] / det
    out[..., 1, 0] = -S[..., 1, 0] / det
    return out


def _quad2(r: np.ndarray, S: np.ndarray) -> np.ndarray:
    """``rᵀ S⁻¹ r`` for ``r (..., 2)`` and ``S (..., 2, 2)`` (broadcast)."""
    det = S[..., 0, 0] * S[..., 1, 1] - S[..., 0, 1] * S[..., 1, 0]
    x, y = r[..., 0], r[..., 1]
    return (S[..., 1, 1] * x * x - (S[..., 0, 1] + S[..., 1, 0]) * x * y + S[..., 0, 0] * y * y) / det


def _distance_tables(points: np.ndarray, covs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(N, N)`` inter-landmark distances and their linearised variances ``uᵀ(Σ_i + Σ_j)u``."""
    delta = points[None, :, :] - points[:, None, :]
    dist = np.hypot(delta[..., 0], delta[..., 1])
    with np.errstate(invalid="ignore", divide="ignore"):
        u = delta / dist[..., None]
    u = np.nan_to_num(u)  # direction undefined where dist == 0
    S = covs[None, :, :, :] + covs[:, None, :, :]
    var = np.einsum("ijk,ijkl,ijl->ij", u, S, u)
    coincident = dist == 0.0  # distinct landmarks at one place: mean variance over directions
    var[coincident] = 0.5 * np.trace(S[coincident], axis1=-2, axis2=-1)
    return dist, var


def _rows_per_chunk(width: int) -> int:
    return max(1, _CHUNK_ELEMENTS // max(1, width))


# ----------------------------------------------------------------------------- unary tests


def unary_candidates(
    points_a: np.ndarray,
    covs_a: np.ndarray,
    points_b: np.ndarray,
    covs_b: np.ndarray,
    confidence: float,
    prior: np.ndarray | None = None,
    prior_cov: np.ndarray | None = None,
    attributes_a: np.ndarray | None = None,
    attributes_b: np.ndarray | None = None,
    attribute_sigma: float | None = None,
    prior_confidence: float | None = None,
) -> np.ndarray:
    """``(Na, Nb)`` boolean mask of the pairings that pass the unary tests.

    With ``prior`` (pose of B's frame in A's frame, covariance ``prior_cov``):
    ``(p_a − T(q_b))ᵀ S⁻¹ (p_a − T(q_b)) ≤ χ²₂(prior_confidence)`` (default ``confidence``) with
    ``S = Σ_a + R Σ_b Rᵀ + J prior_cov Jᵀ``. With attributes ``(N,)`` or ``(N, k)`` of standard
    deviation ``attribute_sigma`` each (so a difference has ``√2·σ``):
    ``Σ (attr_a − attr_b)² / (2σ²) ≤ χ²_k(confidence)``. With neither, every pairing passes.
    """
    Na, Nb = len(points_a), len(points_b)
    mask = np.ones((Na, Nb), dtype=bool)
    if prior is not None:
        R = rotation(float(prior[2]))
        pred = transform_points(prior, points_b)
        J = point_transform_jacobians(float(prior[2]), points_b)
        S_b = R @ covs_b @ R.T + J @ prior_cov @ J.transpose(0, 2, 1)
        r = points_a[:, None, :] - pred[None, :, :]
        d2 = _quad2(r, covs_a[:, None, :, :] + S_b[None, :, :, :])
        mask &= d2 <= chi2_gate(prior_confidence or confidence, 2)
    if attributes_a is not None:
        aa = np.asarray(attributes_a, dtype=float).reshape(Na, -1)
        ab = np.asarray(attributes_b, dtype=float).reshape(Nb, -1)
        diff = aa[:, None, :] - ab[None, :, :]
        d2 = np.sum(diff**2, axis=-1) / (2.0 * float(attribute_sigma) ** 2)
        mask &= d2 <= chi2_gate(confidence, aa.shape[1])
    return mask


def neighbourhood_scores(
    points_a: np.ndarray,
    covs_a: np.ndarray,
    points_b: np.ndarray,
    covs_b: np.ndarray,
    neighbours: int,
    gamma: float,
) -> np.ndarray:
    """``(Na, Nb)`` rotation-invariant agreement of the neighbourhoods of ``a`` and ``b``.

    The descriptor of a landmark is its distances to its ``neighbours`` nearest landmarks in its
    own map; the score of ``(a, b)`` counts a's neighbour distances that have a partner among b's
    within ``gamma`` standard deviations (isotropic approximation of the covariances). Costs
    ``Na·Nb·k²``; used only to cut the candidates down to ``max_candidates``.
    """

    def descriptor(points, covs):
        n = len(points)
        k = min(neighbours, n - 1)
        if k <= 0:
            return np.zeros((n, 0)), np.zeros((n, 0))
        dist = np.hypot(*(points[None, :, :] - points[:, None, :]).transpose(2, 0, 1))
        np.fill_diagonal(dist, np.inf)
        idx = np.argsort(dist, axis=1)[:, :k]
        iso = 0.5 * np.trace(covs, axis1=1, axis2=2)
        return np.take_along_axis(dist, idx, axis=1), iso[:, None] + iso[idx]

    dA, vA = descriptor(points_a, covs_a)
    dB, vB = descriptor(points_b, covs_b)
    Na, Nb = len(points_a), len(points_b)
    scores = np.zeros((Na, Nb))
    if dA.shape[1] == 0 or dB.shape[1] == 0:
        return scores
    step = _rows_per_chunk(Nb * dA.shape[1] * dB.shape[1])
    for lo in range(0, Na, step):
        hi = min(Na, lo + step)
        diff = dA[lo:hi, None, :, None] - dB[None, :, None, :]
        var = vA[lo:hi, None, :, None] + vB[None, :, None, :]
        scores[lo:hi] = np.any(diff * diff <= gamma * gamma * var, axis=3).sum(axis=2)
    return scores


def _bound_candidates(mask: np.ndarray, scores: np.ndarray, max_candidates: int) -> np.ndarray:
    """Keep at most ``max_candidates`` of the ``True`` entries of ``mask`` (best scores first)."""
    per_a = max(1, max_candidates // max(1, int(mask.any(axis=1).sum())))
    s = np.where(mask, scores, -np.inf)
    order = np.argsort(-s, axis=1, kind="stable")[:, :per_a]
    keep = np.zeros_like(mask)
    np.put_along_axis(keep, order, True, axis=1)
    keep &= mask
    if keep.sum() > max_candidates:
        flat = np.flatnonzero(keep)
        best = flat[np.argsort(-scores.ravel()[flat], kind="stable")[:max_candidates]]
        keep = np.zeros_like(mask)
        keep.ravel()[best] = True
    return keep


# ----------------------------------------------------------------------------- pairwise tests


def pairwise_compatibility(
    points_a: np.ndarray,
    covs_a: np.ndarray,
    points_b: np.ndarray,
    covs_b: np.ndarray,
    nodes: np.ndarray,
    confidence: float,
) -> np.ndarray:
    """``(n, n)`` boolean adjacency of the correspondence graph over ``nodes (n, 2)``.

    ``i — j`` iff ``a_i ≠ a_j``, ``b_i ≠ b_j`` and ``Δ² ≤ χ²₁(confidence)·σ_Δ²`` with
    ``Δ = |p_ai − p_aj| − |q_bi − q_bj|`` and ``σ_Δ² = uᵀ(Σ_ai + Σ_aj)u + vᵀ(Σ_bi + Σ_bj)v``.
    Vectorised: the four per-map tables are gathered by column once, then by whole rows in
    blocks of nodes, so the cost is a few passes over ``n²`` numbers.
    """
    ia, ib = nodes[:, 0], nodes[:, 1]
    n = len(nodes)
    Na, Nb = len(points_a), len(points_b)
    gate = chi2_gate(confidence, 1)
    dA, vA = _distance_tables(points_a, covs_a)
    dB, vB = _distance_tables(points_b, covs_b)
    # a variance of -inf on the diagonals fails every test with a1 == a2 or b1 == b2
    np.fill_diagonal(vA, -np.inf)
    np.fill_diagonal(vB, -np.inf)
    # float32 halves the memory traffic of the n² table; its rounding (1e-7 relative) is far
    # below any σ_Δ
    dA, dB = dA.astype(np.float32), dB.astype(np.float32)
    vA, vB = (gate * vA).astype(np.float32), (gate * vB).astype(np.float32)
    if n == Na * Nb and np.array_equal(ia, np.repeat(np.arange(Na), Nb)) and np.array_equal(
        ib, np.tile(np.arange(Nb), Na)
    ):  # every pairing, a-major: pure broadcasting over (a1, b1, a2, b2), no gathers
        adj = np.empty((Na, Nb, Na, Nb), dtype=bool)
        step = _rows_per_chunk(n * Nb)
        for lo in range(0, Na, step):
            hi = min(Na, lo + step)
            diff = dA[lo:hi, None, :, None] - dB[None, :, None, :]
            diff *= diff
            bound = vA[lo:hi, None, :, None] + vB[None, :, None, :]
            np.less_equal(diff, bound, out=adj[lo:hi])
        return adj.reshape(n, n)
    dA, vA, dB, vB = dA[:, ia], vA[:, ia], dB[:, ib], vB[:, ib]  # (Na, n), (Nb, n)
    adj = np.empty((n, n), dtype=bool)
    step = _rows_per_chunk(n)
    for lo in range(0, n, step):
        hi = min(n, lo + step)
        ra, rb = ia[lo:hi], ib[lo:hi]
        diff = dA[ra]
        diff -= dB[rb]
        diff *= diff
        bound = vA[ra]
        bound += vB[rb]
        np.less_equal(diff, bound, out=adj[lo:hi])
    return adj


def _direction_tables(points: np.ndarray, covs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(N, N)`` directions (rad) of the segments ``i → j`` and their linearised variances
    ``wᵀ(Σ_i + Σ_j)w / d²`` (``w`` the unit normal; ``inf`` where the segment has no length)."""
    delta = points[None, :, :] - points[:, None, :]
    direction = np.arctan2(delta[..., 1], delta[..., 0])
    d2 = delta[..., 0] ** 2 + delta[..., 1] ** 2
    normal = np.stack([-delta[..., 1], delta[..., 0]], axis=-1)  # length d
    S = covs[None, :, :, :] + covs[:, None, :, :]
    with np.errstate(invalid="ignore", divide="ignore"):
        var = np.einsum("ijk,ijkl,ijl->ij", normal, S, normal) / (d2 * d2)
    var[d2 == 0.0] = np.inf
    return direction, var


def heading_compatibility(
    points_a: np.ndarray,
    covs_a: np.ndarray,
    points_b: np.ndarray,
    covs_b: np.ndarray,
    nodes: np.ndarray,
    heading: float,
    heading_var: float,
    confidence: float,
) -> np.ndarray:
    """``(n, n)`` boolean: pairs of pairings whose segments agree with a prior heading.

    ``i — j`` iff ``wrap(φ_A(a_i → a_j) − φ_B(b_i → b_j) − heading)² ≤ χ²₁(confidence)·(heading_var
    + σ_φA² + σ_φB²)`` (see ``CCDAConfig.heading_confidence``); ``heading`` (rad) is the prior's
    rotation of B's frame in A's frame and ``heading_var`` (rad²) its variance. Entries with
    ``a_i = a_j`` or ``b_i = b_j`` pass (the distance test excludes them). Same blocked gathers as
    :func:`pairwise_compatibility`.
    """
    ia, ib = nodes[:, 0], nodes[:, 1]
    n = len(nodes)
    gate = chi2_gate(confidence, 1)
    phi_a, var_a = _direction_tables(points_a, covs_a)
    phi_b, var_b = _direction_tables(points_b, covs_b)
    phi_a, var_a, phi_b, var_b = phi_a[:, ia], var_a[:, ia], phi_b[:, ib], var_b[:, ib]  # (N, n)
    adj = np.empty((n, n), dtype=bool)
    step = _rows_per_chunk(n)
    for lo in range(0, n, step):
        hi = min(n, lo + step)
        ra, rb = ia[lo:hi], ib[lo:hi]
        error = wrap_angle(phi_a[ra] - phi_b[rb] - heading)
        with np.errstate(invalid="ignore"):  # inf variance: a point pair of no length passes
            np.less_equal(error * error, gate * (heading_var + var_a[ra] + var_b[rb]), out=adj[lo:hi])
    return adj


# ----------------------------------------------------------------------------- maximum clique


def _greedy_clique(adj: np.ndarray, degree: np.ndarray, seeds: int) -> np.ndarray:
    """A large clique grown greedily from the highest-degree nodes (next member: the candidate
    with most neighbours among the candidates); the largest, sorted. Stops after ``seeds``
    seeds, or three in a row without a larger clique.

    The candidates' inner degrees are updated by subtracting the columns of the candidates
    that leave, which are few once the candidate set is a near-clique.
    """
    best = np.zeros(0, dtype=np.int64)
    stale = 0
    for seed in np.argsort(-degree, kind="stable")[:seeds]:
        if degree[seed] + 1 <= len(best) or stale >= 3:  # no larger clique / no progress
            break
        clique = [int(seed)]
        cand = np.flatnonzero(adj[seed])
        inner = adj[cand][:, cand].sum(axis=1)
        while len(cand):
            v = cand[np.argmax(inner)]
            clique.append(int(v))
            stay = adj[v, cand]
            gone = cand[~stay]  # includes v (no self-loops)
            cand = cand[stay]
            inner = inner[stay] - adj[cand][:, gone].sum(axis=1)
        if len(clique) > len(best):
            best, stale = np.array(clique, dtype=np.int64), 0
        else:
            stale += 1
    return np.sort(best)


def _popcount_rows(words: np.ndarray) -> np.ndarray:
    if hasattr(np, "bitwise_count"):
        return np.bitwise_count(words).sum(axis=1, dtype=np.int64)
    table = np.array([bin(i).count("1") for i in range(256)], dtype=np.int64)  # numpy < 2.0
    return table[words.view(np.uint8)].sum(axis=1)


def _common_neighbours(n: int, u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """``|N(u_e) ∩ N(v_e)|`` for every edge ``(u_e, v_e)`` of the graph on ``n`` nodes with edge
    list ``(u, v)``, by AND + popcount of bit-packed adjacency rows."""
    dense = np.zeros((n, n), dtype=bool)
    dense[u, v] = True
    dense[v, u] = True
    bits = np.packbits(dense, axis=1)
    pad = (-bits.shape[1]) % 8
    if pad:
        bits = np.pad(bits, ((0, 0), (0, pad)))
    words = bits.view(np.uint64)
    common = np.empty(len(u), dtype=np.int64)
    step = _rows_per_chunk(words.shape[1])
    for lo in range(0, len(u), step):
        hi = min(len(u), lo + step)
        common[lo:hi] = _popcount_rows(words[u[lo:hi]] & words[v[lo:hi]])
    return common


def _prune(n: int, u: np.ndarray, v: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """What is left of a graph (``n`` nodes, edges ``u < v``) after removing everything that
    cannot belong to a clique of ``k`` or more nodes.

    Repeats until nothing changes: nodes with fewer than ``k − 1`` neighbours (k-core), then
    edges with fewer than ``k − 2`` common neighbours (k-truss, counted with bitsets). Every
    clique of size ≥ k survives intact, so the maximum clique is preserved whenever it has at
    least ``k`` nodes.

    Returns:
        Original indices ``(n',)`` of the surviving nodes and their edges, renumbered ``0..n'-1``.
    """
    idx = np.arange(n)
    while True:
        while True:  # k-core
            degree = np.bincount(u, minlength=len(idx)) + np.bincount(v, minlength=len(idx))
            keep = degree >= k - 1
            if keep.all():
                break
            renumber = np.cumsum(keep) - 1
            inside = keep[u] & keep[v]
            idx, u, v = idx[keep], renumber[u[inside]], renumber[v[inside]]
        if k <= 2 or len(u) == 0:
            return idx, u, v
        strong = _common_neighbours(len(idx), u, v) >= k - 2
        if strong.all():
            return idx, u, v
        u, v = u[strong], v[strong]


def _forced_members(adj: np.ndarray) -> tuple[list[int], np.ndarray]:
    """Kernel of the maximum-clique problem on a small dense graph.

    Two reductions of the complement graph (where a clique is an independent set), both keeping
    at least one maximum clique: a node adjacent to every other alive node belongs to every
    maximum clique; a node non-adjacent to exactly one alive node ``w`` belongs to some maximum
    clique that leaves ``w`` out. After the CCDA pruning the graph is typically the true clique
    with a few missing edges, which these rules solve almost entirely.

    Returns:
        The forced members, and the mask of nodes left for the exhaustive search.
    """
    n = len(adj)
    missing = ~adj
    np.fill_diagonal(missing, False)
    alive = np.ones(n, dtype=bool)
    forced: list[int] = []
    changed = True
    while changed and alive.any():
        changed = False
        non_neighbours = missing[:, alive].sum(axis=1)
        universal = alive & (non_neighbours == 0)
        if universal.any():
            forced.extend(np.flatnonzero(universal).tolist())
            alive &= ~universal
            changed = True
            continue
        single = np.flatnonzero(alive & (non_neighbours == 1))
        if len(single):
            node = int(single[0])
            other = int(np.flatnonzero(missing[node] & alive)[0])
            forced.append(node)
            alive[[node, other]] = False
            changed = True
    return forced, alive


class _BudgetExhausted(Exception):
    pass


class _BudgetedCliqueSearch(nx.algorithms.clique.MaxWeightClique):
    """networkx's maximum-clique branch and bound (unit weights), stopped after ``budget``
    branches; ``incumbent_nodes`` is then the largest clique found so far."""

    def __init__(self, graph: nx.Graph, budget: int):
        super().__init__(graph, None)
        self.budget = budget
        self.branches = 0

    def expand(self, C, C_weight, P):
        self.branches += 1
        if self.branches > self.budget:
            raise _BudgetExhausted
        super().expand(C, C_weight, P)


def maximum_clique(adj: np.ndarray, min_size: int, seeds: int = 16, max_branches: int = 100_000) -> tuple[np.ndarray, dict]:
    """Maximum clique of the graph with boolean adjacency ``adj (n, n)`` (symmetric, no loops).

    Exact whenever the maximum clique has at least ``min_size`` nodes: a greedy clique gives a
    lower bound ``L``; the graph is pruned (:func:`_prune`) with ``k = max(L, min_size)`` and
    reduced (:func:`_forced_members`); :func:`networkx.max_weight_clique` (branch and bound,
    unit weights) searches what is left, expanding at most ``max_branches`` branches (then the
    largest clique found so far is returned). When nothing of size ``min_size`` exists, the
    greedy clique is returned (smaller than ``min_size``, a lower bound of the maximum).

    Returns:
        Sorted node indices of the clique, and diagnostics ``greedy`` (lower bound),
        ``pruned_nodes``, ``pruned_edges`` (what survived the pruning), ``searched_nodes``
        (what the branch and bound saw), ``branches`` (how many it expanded) and
        ``clique_exact`` (false when the budget stopped it).
    """
    n = len(adj)
    degree = adj.sum(axis=1)
    greedy = _greedy_clique(adj, degree, seeds)
    k = max(len(greedy), min_size)
    rows, cols = np.nonzero(adj)
    upper = rows < cols
    idx, u, v = _prune(n, rows[upper], cols[upper], k)
    info = {"greedy": int(len(greedy)), "pruned_nodes": int(len(idx)), "pruned_edges": int(len(u))}
    info.update(searched_nodes=0, branches=0, clique_exact=True)
    if len(idx) == 0:
        return greedy, info
    sub = np.zeros((len(idx), len(idx)), dtype=bool)
    sub[u, v] = True
    sub[v, u] = True
    forced, rest = _forced_members(sub)
    clique = list(forced)
    if rest.any():
        left = np.flatnonzero(rest)
        info["searched_nodes"] = int(len(left))
        graph = nx.Graph()
        graph.add_nodes_from(left.tolist())
        lu, lv = np.nonzero(np.triu(sub[np.ix_(left, left)], 1))
        graph.add_edges_from(zip(left[lu].tolist(), left[lv].tolist()))
        search = _BudgetedCliqueSearch(graph, max_branches)
        try:
            search.find_max_weight_clique()
        except _BudgetExhausted:
            info["clique_exact"] = False
        info["branches"] = search.branches
        clique.extend(search.incumbent_nodes)
    clique = np.sort(idx[np.array(clique, dtype=np.int64)])
    return (clique if len(clique) >= len(greedy) else greedy), info


# ----------------------------------------------------------------------------- orientation


def _signed_areas(points: np.ndarray, covs: np.ndarray, tri: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Signed areas of triangles ``tri (t, 3)`` and their linearised standard deviations."""
    p1, p2, p3 = points[tri[:, 0]], points[tri[:, 1]], points[tri[:, 2]]
    e2, e3 = p2 - p1, p3 - p1
    area = 0.5 * (e2[:, 0] * e3[:, 1] - e2[:, 1] * e3[:, 0])
    g2 = 0.5 * np.stack([e3[:, 1], -e3[:, 0]], axis=1)  # ∂area/∂p2
    g3 = 0.5 * np.stack([-e2[:, 1], e2[:, 0]], axis=1)  # ∂area/∂p3
    g1 = -(g2 + g3)
    var = np.zeros(len(tri))
    for corner, g in enumerate((g1, g2, g3)):
        S = covs[tri[:, corner]]
        var += g[:, 0] ** 2 * S[:, 0, 0] + 2.0 * g[:, 0] * g[:, 1] * S[:, 0, 1] + g[:, 1] ** 2 * S[:, 1, 1]
    return area, np.sqrt(var)


def mirror_votes(
    points_a: np.ndarray,
    covs_a: np.ndarray,
    points_b: np.ndarray,
    covs_b: np.ndarray,
    max_triangles: int = 2000,
    sigmas: float = 3.0,
) -> tuple[int, int]:
    """Orientation votes of matched points ``points_a[k] ↔ points_b[k]`` (``(m, 2)`` each).

    Every triangle of matched points whose signed area is at least ``sigmas`` standard
    deviations from zero in both maps votes: same sign (proper rotation) or opposite sign
    (reflection). All triangles when there are at most ``max_triangles``, else that many drawn
    with a fixed seed (deterministic).

    Returns:
        ``(same, opposite)`` vote counts; a mirror image has ``opposite > same``.
    """
    m = len(points_a)
    if m < 3:
        return 0, 0
    if math.comb(m, 3) <= max_triangles:
        tri = np.array(list(combinations(range(m), 3)), dtype=np.int64)
    else:
        tri = np.random.default_rng(0).integers(0, m, (max_triangles, 3))
        tri = tri[(tri[:, 0] != tri[:, 1]) & (tri[:, 1] != tri[:, 2]) & (tri[:, 0] != tri[:, 2])]
    area_a, sd_a = _signed_areas(points_a, covs_a, tri)
    area_b, sd_b = _signed_areas(points_b, covs_b, tri)
    significant = (np.abs(area_a) > sigmas * sd_a) & (np.abs(area_b) > sigmas * sd_b)
    same = np.sign(area_a) == np.sign(area_b)
    return int(np.sum(significant & same)), int(np.sum(significant & ~same))


# ----------------------------------------------------------------------------- SE(2) fit


def fit_se2(
    points_a: np.ndarray,
    covs_a: np.ndarray,
    points_b: np.ndarray,
    covs_b: np.ndarray,
    max_iterations: int = 20,
    start: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray, float, np.ndarray] | None:
    """Weighted least-squares pose ``T`` of B's frame in A's frame from matched points.

    Minimises ``Σ r_kᵀ S_k⁻¹ r_k``, ``r_k = p_k − T(q_k)``, ``S_k = Σ_a,k + R Σ_b,k Rᵀ``, by
    Gauss–Newton from the closed-form 2D Kabsch/Umeyama fit (:func:`~submap_slam.geometry.align_se2`).

    Returns:
        ``(T (3,), covariance (3, 3) = (Σ J_kᵀ S_k⁻¹ J_k)⁻¹, χ² = Σ r_kᵀ S_k⁻¹ r_k,
        per-pairing terms (m,))``, or ``None`` when the rotation is unobservable (fewer than
        two distinct points of B) or the normal equations are singular.
    """
    centre = points_b.mean(axis=0)
    spread = np.abs(points_b - centre).max() if len(points_b) else 0.0
    if len(points_b) < 2 or spread <= 1e-9 * (1.0 + np.abs(centre).max()):
        return None  # the rotation is unobservable
    T = align_se2(points_b, points_a) if start is None else np.array(start, dtype=float)

    def normal_equations(T):
        R = rotation(float(T[2]))
        S = covs_a + R @ covs_b @ R.T
        J = point_transform_jacobians(float(T[2]), points_b)
        r = points_a - transform_points(T, points_b)
        JtW = J.transpose(0, 2, 1) @ _inv2(S)
        H = np.einsum("kij,kjl->il", JtW, J)
        g = np.einsum("kij,kj->i", JtW, r)
        return H, g, r, S

    try:
        for _ in range(max_iterations):
            H, g, _, _ = normal_equations(T)
            step = np.linalg.solve(H, g)
            T = T + step
            T[2] = wrap_angle(float(T[2]))
            if np.all(np.abs(step) < 1e-12 + 1e-10 * np.abs(T)):
                break
        H, _, r, S = normal_equations(T)
        cov = np.linalg.inv(H)
    except np.linalg.LinAlgError:
        return None
    if not (np.all(np.isfinite(cov)) and np.all(np.isfinite(T))):
        return None
    terms = _quad2(r, S)
    return T, 0.5 * (cov + cov.T), float(terms.sum()), terms


def false_alarms(
    m: np.ndarray | int,
    hypotheses: int,
    points_a: np.ndarray,
    covs_a: np.ndarray,
    covs_b: np.ndarray,
    n_b: int,
    confidence: float,
) -> np.ndarray | float:
    """Expected number of chance matches of ``m`` or more pairings (an a-contrario bound).

    Each of ``hypotheses`` two-pairing hypotheses (the graph's edges) fixes a transform; a
    landmark of B unrelated to A then falls within the χ²₂(confidence) gate of some landmark of
    A with probability ``p`` = (summed gate areas) / (area of A's convex hull), so the other
    ``m − 2`` matches happen by chance with probability ``P[Binomial(n_b − 2, p) ≥ m − 2]``. The
    bound is ``hypotheses · P``. Approximate (landmarks uniform over the hull, full overlap),
    used only to reject insignificant matches when no prior constrains them.
    """
    S = covs_a + covs_b.mean(axis=0)
    gate_area = math.pi * chi2_gate(confidence, 2) * np.sqrt(np.linalg.det(S))
    try:
        area = ConvexHull(points_a).volume if len(points_a) >= 3 else 0.0
    except QhullError:  # collinear or coincident landmarks
        area = 0.0
    p = min(1.0, float(gate_area.sum()) / area) if area > 0.0 else 1.0
    m = np.asarray(m)
    tail = np.where(m <= 2, 1.0, binom.sf(m - 3, max(n_b - 2, 0), p))
    out = max(hypotheses, 1) * tail
    return float(out) if out.ndim == 0 else out


def significant_size(
    hypotheses: int,
    points_a: np.ndarray,
    covs_a: np.ndarray,
    covs_b: np.ndarray,
    n_b: int,
    confidence: float,
    max_false_alarms: float,
) -> int:
    """Smallest ``m`` with :func:`false_alarms` ``≤ max_false_alarms`` (``n_b + 1`` if none)."""
    m = np.arange(2, n_b + 1)
    ok = np.flatnonzero(false_alarms(m, hypotheses, points_a, covs_a, covs_b, n_b, confidence) <= max_false_alarms)
    return int(m[ok[0]]) if len(ok) else n_b + 1


# ----------------------------------------------------------------------------- matching


def validate_landmark_map(points, covs, name: str) -> tuple[np.ndarray, np.ndarray]:
    """``points (N, 2)`` and ``covs (N, 2, 2)`` as float arrays; ``ValueError`` naming ``name`` if malformed."""
    points = np.asarray(points, dtype=float)
    covs = np.asarray(covs, dtype=float)
    if points.ndim != 2 or points.shape[1] != 2:
        raise ValueError(f"points_{name} must have shape (N, 2), got {points.shape}")
    if covs.shape != (len(points), 2, 2):
        raise ValueError(f"covs_{name} must have shape ({len(points)}, 2, 2), got {covs.shape}")
    if not (np.isfinite(points).all() and np.isfinite(covs).all()):
        raise ValueError(f"points_{name} and covs_{name} must be finite")
    return points, covs


def _mapped(T, cov, q, cq) -> tuple[np.ndarray, np.ndarray]:
    """Map B's points ``q`` ``(n, 2)`` (covariances ``cq`` ``(n, 2, 2)``) into A's frame by the
    fitted transform ``T`` ``(3,)`` with covariance ``cov`` ``(3, 3)``: the points and their
    covariances ``R cq Rᵀ + J cov Jᵀ``."""
    R = rotation(float(T[2]))
    J = point_transform_jacobians(float(T[2]), q)
    return transform_points(T, q), R @ cq @ R.T + J @ cov @ J.transpose(0, 2, 1)


def _complete(pairs, T, cov, pa, ca, pb, cb, allowed, confidence):
    """Add the pairings of unmatched landmarks individually compatible with ``T`` (its
    covariance included) and unambiguous: the only candidate of their ``a`` and of their ``b``."""
    free_a = np.setdiff1d(np.arange(len(pa)), pairs[:, 0])
    free_b = np.setdiff1d(np.arange(len(pb)), pairs[:, 1])
    if len(free_a) == 0 or len(free_b) == 0:
        return pairs
    mapped, S_b = _mapped(T, cov, pb[free_b], cb[free_b])
    r = pa[free_a][:, None, :] - mapped[None, :, :]
    d2 = _quad2(r, ca[free_a][:, None, :, :] + S_b[None, :, :, :])
    ok = (d2 <= chi2_gate(confidence, 2)) & allowed[np.ix_(free_a, free_b)]
    # unambiguous only: the single candidate of its a and of its b (no guess between neighbours)
    ok &= (ok.sum(axis=1, keepdims=True) == 1) & (ok.sum(axis=0, keepdims=True) == 1)
    rows, cols = np.nonzero(ok)
    extra = np.stack([free_a[rows], free_b[cols]], axis=1)
    return np.concatenate([pairs, extra])


def _explained(nodes, T, cov, pa, ca, pb, cb, confidence) -> np.ndarray:
    """``(n,)`` bool: the pairings ``nodes`` ``(n, 2)`` individually compatible with the
    transform ``T`` (covariance ``cov`` ``(3, 3)`` included) at χ²₂ ``confidence``."""
    mapped, S_b = _mapped(T, cov, pb[nodes[:, 1]], cb[nodes[:, 1]])
    return _quad2(pa[nodes[:, 0]] - mapped, ca[nodes[:, 0]] + S_b) <= chi2_gate(confidence, 2)


def _rival_match(nodes, adj, T, cov, pa, ca, pb, cb, config: "CCDAConfig", size: int, min_clique: int) -> int:
    """Size of a rival of the match at ``T``: a clique of at least ``max(size, min_clique)``
    pairings among those ``T`` does not explain, not a mirror image, whose own fit passes the
    joint test; ``0`` if there is none."""
    size = max(size, min_clique)
    others = np.flatnonzero(~_explained(nodes, T, cov, pa, ca, pb, cb, config.completion_confidence or config.confidence))
    if len(others) < size:
        return 0
    sub, _ = maximum_clique(adj[np.ix_(others, others)], size, config.greedy_seeds, config.max_clique_branches)
    if len(sub) < size:
        return 0
    pairs = nodes[others[sub]]
    same, opposite = mirror_votes(pa[pairs[:, 0]], ca[pairs[:, 0]], pb[pairs[:, 1]], cb[pairs[:, 1]])
    if opposite > same:
        return 0
    fit = fit_se2(pa[pairs[:, 0]], ca[pairs[:, 0]], pb[pairs[:, 1]], cb[pairs[:, 1]], config.max_iterations)
    if fit is None or fit[2] > chi2_gate(config.joint_confidence, 2 * len(pairs) - 3):
        return 0
    return len(pairs)


def match_maps(
    points_a: np.ndarray,
    covs_a: np.ndarray,
    points_b: np.ndarray,
    covs_b: np.ndarray,
    config: CCDAConfig | None = None,
    prior: np.ndarray | None = None,
    prior_cov: np.ndarray | None = None,
    attributes_a: np.ndarray | None = None,
    attributes_b: np.ndarray | None = None,
    attribute_sigma: float | None = None,
) -> tuple[MapMatch | None, dict]:
    """Match the landmarks of map B to those of map A by CCDA (see the module docstring).

    Args:
        points_a: ``(Na, 2)`` landmark positions of map A, metres, in A's frame.
        covs_a: ``(Na, 2, 2)`` their marginal covariances.
        points_b: ``(Nb, 2)`` landmark positions of map B in B's frame.
        covs_b: ``(Nb, 2, 2)`` their marginal covariances.
        config: settings (defaults when ``None``).
        prior: ``(3,)`` prior pose of B's frame in A's frame, or ``None`` (no pose prior).
        prior_cov: ``(3, 3)`` its covariance; required with ``prior``.
        attributes_a: ``(Na,)`` or ``(Na, k)`` landmark attributes (e.g. tree diameters), or None.
        attributes_b: ``(Nb,)`` or ``(Nb, k)``, required with ``attributes_a``.
        attribute_sigma: standard deviation of one attribute value, required with attributes.

    Returns:
        The match, or ``None`` when rejected, and diagnostics (keys present once their stage
        ran): ``nodes`` (pairings passing the unary tests), ``graph_nodes`` (after the
        ``max_candidates`` bound), ``edges``, ``significant_size`` (no-prior case),
        ``min_clique`` (the minimum size applied), ``greedy``, ``pruned_nodes``,
        ``pruned_edges``, ``searched_nodes`` (what the branch and bound saw), ``clique_size``,
        ``clique`` (``(k, 2)`` pairs; when smaller than ``min_clique`` a lower bound of the
        maximum), ``mirror_votes`` ``(same, opposite)``, ``completed`` (pairings added after
        the fit), ``dropped`` (removed by the joint test), ``chi2``, ``dof``,
        ``chi2_threshold``, ``false_alarms`` (no-prior case), ``reason`` (``None`` when
        accepted, else :data:`REASON_TOO_FEW`, :data:`REASON_MIRROR`, :data:`REASON_JOINT`,
        :data:`REASON_DEGENERATE` or :data:`REASON_AMBIGUOUS`), ``rival_size`` (the ambiguity
        test's rival, 0 if none), ``time`` (seconds) and ``timings`` per stage.
    """
    t_start = time.perf_counter()
    config = config or CCDAConfig()
    pa, ca = validate_landmark_map(points_a, covs_a, "a")
    pb, cb = validate_landmark_map(points_b, covs_b, "b")
    if prior is not None:
        prior = np.asarray(prior, dtype=float).reshape(3)
        if prior_cov is None:
            raise ValueError("prior_cov is required with prior")
        prior_cov = np.asarray(prior_cov, dtype=float).reshape(3, 3)
    if (attributes_a is None) != (attributes_b is None):
        raise ValueError("attributes_a and attributes_b go together")
    if attributes_a is not None and (attribute_sigma is None or attribute_sigma <= 0):
        raise ValueError("attribute_sigma (> 0) is required with attributes")
    constrained = prior is not None or attributes_a is not None
    min_clique = config.min_clique
    if not constrained and config.min_clique_no_prior is not None:
        min_clique = config.min_clique_no_prior

    timings: dict[str, float] = {}
    diag: dict = {"min_clique": min_clique, "reason": None, "timings": timings}

    def finish(match: MapMatch | None, reason: str | None):
        diag["reason"] = reason
        diag["time"] = time.perf_counter() - t_start
        return match, diag

    t = time.perf_counter()
    unary = unary_candidates(
        pa, ca, pb, cb, config.confidence, prior, prior_cov, attributes_a, attributes_b, attribute_sigma,
        config.prior_confidence,
    )
    diag["nodes"] = int(unary.sum())
    # completion tests positions against the fitted transform, far tighter than the prior, so
    # only the attributes restrict it, at the completion confidence
    completable = unary_candidates(
        pa, ca, pb, cb, config.completion_confidence or config.confidence,
        None, None, attributes_a, attributes_b, attribute_sigma,
    )
    keep = unary
    if diag["nodes"] > config.max_candidates:
        scores = neighbourhood_scores(
            pa, ca, pb, cb, config.descriptor_neighbours, math.sqrt(chi2_gate(config.confidence, 1))
        )
        keep = _bound_candidates(unary, scores, config.max_candidates)
    nodes = np.argwhere(keep)
    diag["graph_nodes"] = len(nodes)
    timings["unary"] = time.perf_counter() - t
    # a clique is one-to-one: fewer distinct landmarks on either side than min_clique cannot hold one
    if min(len(np.unique(nodes[:, 0])), len(np.unique(nodes[:, 1]))) < min_clique:
        diag.update(clique_size=0, clique=np.zeros((0, 2), dtype=np.int64))
        if len(nodes) == 0:
            diag["edges"] = 0
        return finish(None, REASON_TOO_FEW)

    t = time.perf_counter()
    adj = pairwise_compatibility(pa, ca, pb, cb, nodes, config.confidence)
    if prior is not None and config.heading_confidence is not None:
        adj &= heading_compatibility(pa, ca, pb, cb, nodes, float(prior[2]), float(prior_cov[2, 2]), config.heading_confidence)
    diag["edges"] = int(adj.sum()) // 2
    timings["edges"] = time.perf_counter() - t

    significance = not constrained and config.max_false_alarms is not None
    if significance:  # a smaller clique would be rejected anyway: prune with this size
        args = (max(diag["edges"], 1), pa, ca, cb, len(pb), config.confidence)
        diag["significant_size"] = significant_size(*args, config.max_false_alarms)
        min_clique = max(min_clique, diag["significant_size"])
        diag["min_clique"] = min_clique

    t = time.perf_counter()
    clique_idx, info = maximum_clique(adj, min_clique, config.greedy_seeds, config.max_clique_branches)
    diag.update(info)
    clique = nodes[clique_idx]
    diag["clique_size"] = len(clique)
    diag["clique"] = clique
    timings["clique"] = time.perf_counter() - t
    if len(clique) < min_clique:
        return finish(None, REASON_TOO_FEW)

    t = time.perf_counter()
    votes = mirror_votes(pa[clique[:, 0]], ca[clique[:, 0]], pb[clique[:, 1]], cb[clique[:, 1]])
    diag["mirror_votes"] = votes
    if votes[1] > votes[0]:
        timings["fit"] = time.perf_counter() - t
        return finish(None, REASON_MIRROR)

    def fit(pairs, start=None):
        return fit_se2(
            pa[pairs[:, 0]], ca[pairs[:, 0]], pb[pairs[:, 1]], cb[pairs[:, 1]], config.max_iterations, start
        )

    pairs = clique
    result = fit(pairs)
    diag["completed"] = 0
    if result is not None and config.completion_confidence is not None:
        grown = _complete(pairs, result[0], result[1], pa, ca, pb, cb, completable, config.completion_confidence)
        if len(grown) > len(pairs):
            diag["completed"] = len(grown) - len(pairs)
            pairs = grown
            result = fit(pairs, result[0])
    dropped = []
    while True:
        if result is None:
            timings["fit"] = time.perf_counter() - t
            return finish(None, REASON_DEGENERATE)
        T, cov, stat, terms = result
        dof = 2 * len(pairs) - 3
        threshold = chi2_gate(config.joint_confidence, dof)
        diag.update(chi2=stat, dof=dof, chi2_threshold=threshold, dropped=dropped)
        if stat <= threshold:
            break
        if len(pairs) - 1 < min_clique:
            timings["fit"] = time.perf_counter() - t
            return finish(None, REASON_JOINT)
        worst = int(np.argmax(terms))
        dropped.append(tuple(int(i) for i in pairs[worst]))
        pairs = np.delete(pairs, worst, axis=0)
        result = fit(pairs, T)
    if significance:
        diag["false_alarms"] = false_alarms(len(pairs), *args)
    if config.ambiguity_margin is not None:
        rival = _rival_match(nodes, adj, T, cov, pa, ca, pb, cb, config, len(pairs) - config.ambiguity_margin, min_clique)
        diag["rival_size"] = rival
        if rival:
            timings["fit"] = time.perf_counter() - t
            return finish(None, REASON_AMBIGUOUS)
    order = np.argsort(pairs[:, 0], kind="stable")
    match = MapMatch(
        pairs=pairs[order].astype(np.int64),
        transform=T,
        covariance=cov,
        chi2=stat,
        clique_size=len(clique),
    )
    timings["fit"] = time.perf_counter() - t
    return finish(match, None)
