"""Association between submaps: global landmark ids, and loop closures with their constraints.

Each closed submap's landmarks get *global ids*. With known association they are the dataset's
ids. Otherwise a landmark is paired

- with the previous submap's landmarks under the exact chain prior (the new base is the previous
  end pose, correlated with the previous landmarks; one-to-one gated assignment);
- with older submaps' landmarks by CCDA or JCBB (:mod:`~submap_slam.association`), the
  candidates being the submaps whose landmark footprints may overlap the new one's within the
  uncertainty of their relative pose, composed along the *submap graph* (networkx; nodes: bases,
  edges: the submaps' end poses and accepted loop closures, each a relative pose with its
  covariance). Consecutive candidates too small to match alone are matched as one map
  (:class:`RegionMap`). A closure found is fused only if it is pairwise consistent with the others (PCM,
  :mod:`~submap_slam.association.pcm`); its transform goes to the fusion strategy, its pairings
  give the new landmarks old ids, and two old ids paired with one landmark are merged.

Unpaired landmarks get fresh ids. A candidate whose relative pose is unknown (across a kidnap)
is matched without a prior, and a closure found so moves the unanchored piece of map into place
(:class:`~.relocalisation.UnanchoredPieces`).
"""

from __future__ import annotations

import math
from collections import Counter
from collections.abc import Sequence
from dataclasses import dataclass

import networkx as nx
import numpy as np
from scipy.optimize import linear_sum_assignment
from scipy.stats import chi2

from ...association.ccda import REASON_TOO_FEW, false_alarms, fit_se2, match_maps
from ...association.jcbb import jcbb_match_maps
from ...association.pcm import LoopClosureHypothesis, PairwiseConsistency, SubmapChain
from ...fusion.strategies import FusionStrategy
from ...geometry import (
    compose,
    compose_jacobians,
    compose_jacobians_many,
    inverse,
    inverse_jacobian,
    inverse_jacobians_many,
    point_transform_jacobians,
    rotation,
    transform_points,
    wrap_angle,
)
from .calibration import DisagreementScale
from .config import SubmapConfig
from .record import Submap
from .relative_poses import RelativePoseGraph
from .relocalisation import UnanchoredPieces

__all__ = ["RegionMap", "SubmapMatcher", "prior_disagreement"]

REASON_REGION_NOT_SIGNIFICANT = "not significant (a region of small submaps)"


class SubmapMatcher:
    """Global ids of the closed submaps' landmarks, the submap graph, and the loop closures.

    Args:
        config: the submap configuration (``loop_closure``, ``relocalisation.no_prior_sigma``).
        known: known association (global ids are the dataset's ids).
        fusion: the global graph, for the bases' estimates, loop closures and landmark merges.
        pieces: the unanchored pieces of map after kidnaps.
        counts: where matching events are counted (``consecutive_matches``, ``loop_*``,
            ``landmark_merges``, ``landmark_conflicts``, ``relocalisations``).
    """

    def __init__(self, config: SubmapConfig, known: bool, fusion: FusionStrategy, pieces: UnanchoredPieces, counts: Counter):
        self.lc = config.loop_closure
        self.no_prior_sigma = config.relocalisation.no_prior_sigma
        self.known = known
        self.fusion = fusion
        self.pieces = pieces
        self.counts = counts
        self.global_of: dict[int, int] = {}
        """Run label → global landmark id, for every closed submap's landmarks."""
        self._merged: dict[int, int] = {}  # global id merged into another
        self.next_global = 0
        """The next fresh global id."""
        self.graph = nx.Graph()
        """The submap graph: node ``i`` is base ``B_i``; edge ``(i, j)`` with ``i < j`` holds
        ``rel`` ``(3,)``, ``B_j`` in ``B_i``'s frame, its covariance ``cov`` ``(3, 3)`` and ``kind``
        (``"sequential"``: a submap's end pose; ``"loop"``: a loop closure)."""
        self.graph.add_node(0)
        self.relative_poses = RelativePoseGraph()
        """The same edges as arrays, for the relative-pose priors (:meth:`relative_priors`)."""
        self.chain = SubmapChain()
        self._submaps_of: dict[int, list[int]] = {}  # known ids: label → the closed submaps holding it, in order
        self.consistency = PairwiseConsistency(float(chi2.ppf(self.lc.pcm_confidence, 3)), self.lc.pcm_window)
        self.disagreement = DisagreementScale(self.lc.scale_min_pairs)
        """The variance factor of consecutive submaps' disagreement (:mod:`.calibration`)."""
        self.prior_fit = DisagreementScale(math.ceil(2 * self.lc.scale_min_pairs / 3), dof=3)
        """The variance factor of the relative-pose priors, from the fused closures' disagreement with them."""
        self.agreement_gate = float(chi2.ppf(self.lc.prior_agreement_confidence, 3))
        """The χ²₃ gate of a match's transform against its prior (under the graph's covariance)."""
        self.clique_sizes: list[int] = []
        self._footprints = np.zeros((0, 4))  # per submap: landmark centre (base frame, 2), radius, landmarks

    @property
    def scale(self) -> float:
        """The factor applied to the stated covariances in the consecutive submaps' gate."""
        return self.disagreement.scale if self.lc.calibrate_scale else 1.0

    @property
    def prior_scale(self) -> float:
        """The factor applied to the relative-pose priors' covariances (``calibrate_prior``), at
        least 1: the closures the fit sees are those the prior's own gates let the matcher find,
        so a fit below 1 says the gates select, not that the graph is underconfident (narrowing
        them lost a correct closure of random world 2: 0.06 → 0.29 m)."""
        return max(1.0, self.prior_fit.scale) if self.lc.calibrate_prior else 1.0

    def canonical(self, g: int) -> int:
        """The global id ``g`` was merged into (``g`` itself if none)."""
        while g in self._merged:
            g = self._merged[g]
        return g

    def merged(self) -> dict[int, int]:
        """Every merged global id → the id it was merged into, followed to the end (O(merges))."""
        return {g: self.canonical(g) for g in self._merged}

    def final_labels(self, labels: np.ndarray) -> np.ndarray:
        """Run labels ``(k,)`` → canonical global ids (-1: not in a closed submap)."""
        if self.known:
            return labels
        lookup = self.global_of
        return np.array([self.canonical(lookup[lb]) if lb in lookup else -1 for lb in labels.tolist()], dtype=np.int64)

    # ----------------------------------------------------------------- a new submap
    def assign(self, submap: Submap, submaps: Sequence[Submap]) -> np.ndarray:
        """Global ids ``(m,)`` of the new submap's landmarks; loop closures found on the way go
        to the fusion strategy. ``submaps``: all closed submaps, the new one last."""
        lm = submap.landmarks
        centre = lm.mean(axis=0) if len(lm) else np.zeros(2)
        radius = float(np.max(np.hypot(*(lm - centre).T))) if len(lm) else 0.0
        self._footprints = np.vstack([self._footprints, [*centre, radius, len(lm)]])
        if self.known:
            for label in submap.labels.tolist():
                self.global_of[label] = label
            if self.fusion.uses_loop_factors and self.lc.enabled:
                self._known_loop_closures(submap, submaps)
            return submap.labels.copy()
        gids = np.full(len(submap.labels), -1, dtype=np.int64)
        if submap.index > 0 and submap.index - 1 not in self.pieces.broken:
            self._match_consecutive(submaps[submap.index - 1], submap, gids)
        if self.lc.enabled:
            self._match_loops(submap, submaps, gids)
        fresh = gids < 0
        gids[fresh] = np.arange(self.next_global, self.next_global + np.count_nonzero(fresh))
        self.next_global += int(np.count_nonzero(fresh))
        for label, g in zip(submap.labels.tolist(), gids.tolist()):
            self.global_of[label] = g
        for alias, label in submap.aliases.items():  # landmarks merged inside the submap
            self.global_of[alias] = self.global_of[label]
        return gids

    def add_sequential(self, submap: Submap) -> None:
        """The edge of the new submap's end pose, ``B_j → B_{j+1}``, in the submap graph and the chain."""
        j = submap.index
        self._add_edge(j, j + 1, submap.end_pose, submap.end_cov, "sequential")
        self.chain.append(submap.end_pose, submap.end_cov)

    def _add_edge(self, u: int, v: int, rel: np.ndarray, cov: np.ndarray, kind: str) -> None:
        """An edge ``u < v`` of the submap graph: ``B_v`` in ``B_u``'s frame ``(3,)``, its covariance ``(3, 3)``."""
        self.graph.add_edge(u, v, rel=rel, cov=cov, kind=kind)
        self.relative_poses.add_edge(u, v, rel, cov)

    def _gid(self, submap: Submap, row: int) -> int:
        return self.global_of[int(submap.labels[row])]

    def _match_consecutive(self, previous: Submap, submap: Submap, gids: np.ndarray) -> None:
        """Pair the previous submap's landmarks with the new one's under the exact chain prior.

        The new base is the previous end pose ``x_e``, so a previous landmark ``p`` is predicted at
        ``⊖x_e ⊕ p`` in the new frame; its covariance comes from the previous submap's joint
        block of ``(x_e, p)`` (they are correlated), the new landmark's from the new submap.
        """
        if len(previous.labels) == 0 or len(submap.labels) == 0:
            return
        x_e = previous.end_pose
        inv = inverse(x_e)
        predicted = transform_points(inv, previous.landmarks)  # (na, 2) in the new frame
        na = len(previous.labels)
        covs = np.empty((na, 2, 2))
        J_inv = inverse_jacobian(x_e)
        for a in range(na):  # per landmark of a bounded submap, not of the map
            _, block = previous.landmark_block(np.array([a]))
            J_pose, J_point = compose_jacobians(inv, np.array([*previous.landmarks[a], 0.0]))
            J = np.hstack([J_pose[:2] @ J_inv, J_point[:2, :2]])
            covs[a] = J @ block @ J.T
        gate = float(chi2.ppf(self.lc.consecutive_confidence, 2)) * self.scale  # stated units
        pairs, d2 = _gated_assignment(predicted, covs, submap.landmarks, submap.landmark_covs, gate)
        for a, b in pairs:
            gids[b] = self._gid(previous, a)
        self.counts["consecutive_matches"] += len(pairs)
        self.disagreement.add(d2, gate)

    # ----------------------------------------------------------------- the submap graph
    def relative_priors(self, j: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Pose of every base in base ``j``'s frame, composed along the cheapest path of the
        submap graph (edge cost: trace of the edge covariance): ``means (n, 3)``, ``covs (n, 3, 3)``
        and ``reached (n,)`` for bases ``0 … n − 1`` (:class:`.relative_poses.RelativePoseGraph`)."""
        return self.relative_poses.from_base(j)

    def chain_base_covariances(self, start: np.ndarray, start_cov: np.ndarray) -> dict[int, np.ndarray]:
        """World covariances ``(3, 3)`` of the bases composed from the start (``(3,)``, ``(3, 3)``)
        along the submap graph: the fallback when the global marginals cannot be computed."""
        means, covs, reached = self.relative_priors(0)
        nodes = np.flatnonzero(reached)
        J_a, J_b = compose_jacobians_many(np.tile(np.asarray(start, dtype=float), (len(nodes), 1)), means[nodes])
        world = J_a @ start_cov @ J_a.transpose(0, 2, 1) + J_b @ covs[nodes] @ J_b.transpose(0, 2, 1)
        return dict(zip(nodes.tolist(), world))

    def loop_edges(self) -> list[tuple[int, int, np.ndarray]]:
        """The accepted loop closures ``(i, j, B_j in B_i's frame (3,))``."""
        return [(u, v, data["rel"]) for u, v, data in self.graph.edges(data=True) if data["kind"] == "loop"]

    def proposals(self) -> list[tuple[int, int, np.ndarray]]:
        """Every closure the matcher proposed (before the consistency check, when PCM is on)."""
        if self.lc.pcm:
            return [(h.i, h.j, np.asarray(h.transform, dtype=float)) for h in self.consistency.hypotheses]
        return self.loop_edges()

    # ----------------------------------------------------------------- loop closures
    def _candidates(self, submap: Submap) -> list[tuple[int, np.ndarray]]:
        """Older submaps (not the previous one) whose footprints may overlap the new one's within
        the graph's relative-pose covariance times :attr:`prior_scale`, each with the graph's
        covariance ``(3, 3)`` of the new base in its frame, in index order. One with fewer
        landmarks than the matcher needs is kept: it may be matched with its neighbours
        (:meth:`_regions`)."""
        j = submap.index
        if j < 2 or len(submap.labels) < self.lc.min_matched:
            return []
        means, covs, reached = self.relative_priors(j)  # poses of the bases in B_j's frame
        old = self._footprints[: j - 1]
        centres, radii = old[:, :2], old[:, 2]
        means, covs = means[: j - 1], covs[: j - 1]
        J_a, _ = compose_jacobians_many(means, np.column_stack([centres, np.zeros(j - 1)]))
        spread = J_a[:, :2] @ covs @ J_a[:, :2].transpose(0, 2, 1) * self.prior_scale
        sigma = np.sqrt(np.linalg.eigvalsh(spread)[:, -1])
        gap = np.hypot(*(transform_points(means, centres) - self._footprints[j, :2]).T) - radii - self._footprints[j, 2]
        near = np.flatnonzero((old[:, 3] > 0) & reached[: j - 1] & (gap <= self.lc.candidate_sigmas * sigma))
        J = inverse_jacobians_many(means[near])
        return list(zip(near.tolist(), J @ covs[near] @ J.transpose(0, 2, 1)))  # covariance of B_j in B_i's frame

    def _regions(self, candidates: list[tuple[int, np.ndarray]], submaps: Sequence[Submap]) -> list[list[tuple[int, np.ndarray]]]:
        """Candidates grouped for matching: each on its own, except that consecutive candidates
        each with fewer landmarks than the matcher needs (submaps without landmarks between
        them skipped, the chain unbroken) form one run, matched as one map (:meth:`_region_map`):
        a stretch of old path seen in pieces too small to match. Candidates matched without a
        prior stay alone (across a kidnap each old submap is placed on its own). A run with
        fewer landmarks in all than the matcher needs is dropped.

        Only small submaps are joined: joining large ones too adds chance pairings to maps that
        match on their own (measured: a grid world went from 4.6× to 105× the batch ATE). A match
        of a run must also be significant (:meth:`match`): in a dense arena (MRCLAM) chance
        4-cliques among the pieces of several submaps are common (robot 1 went from 0.25 to
        2.26 m without that test)."""
        runs: list[list[tuple[int, np.ndarray]]] = []
        small = lambda k: len(submaps[k].labels) < self.lc.min_matched  # noqa: E731
        for candidate in candidates:
            i, cov = candidate
            last = runs[-1] if runs else None
            if (last is not None and small(i) and small(last[-1][0]) and not self._blind(cov)
                    and not self._blind(last[-1][1]) and self._linked(last[-1][0], i, submaps)):
                last.append(candidate)
            else:
                runs.append([candidate])
        return [run for run in runs if sum(len(submaps[i].labels) for i, _ in run) >= self.lc.min_matched]

    def _blind(self, prior_cov: np.ndarray) -> bool:
        """Whether a relative-pose prior is too wide to gate: matched without it."""
        return bool(np.sqrt(np.linalg.eigvalsh(prior_cov[:2, :2])[-1]) > self.no_prior_sigma)

    def _linked(self, m: int, n: int, submaps: Sequence[Submap]) -> bool:
        """Whether submaps ``m < n`` follow each other along the chain: no kidnap between them
        and no landmark in the submaps strictly between."""
        return all(k not in self.pieces.broken for k in range(m, n)) and all(
            len(submaps[k].labels) == 0 for k in range(m + 1, n)
        )

    def _region_map(self, run: list[tuple[int, np.ndarray]], submaps: Sequence[Submap]) -> "RegionMap":
        """The landmarks of a run of consecutive submaps in one frame: that of the member with
        the most landmarks (the reference ``r``).

        A member ``m``'s landmark ``p`` is carried to ``r``'s frame by ``T_rm ⊕ p``, ``T_rm`` the
        current estimate of base ``m`` in base ``r``'s frame; its covariance adds ``T_rm``'s
        uncertainty along the chain (``J C_rm Jᵀ``, :class:`~submap_slam.association.pcm.SubmapChain`)
        to ``R Σ_p Rᵀ``. Members of a run are consecutive, so ``C_rm`` is small. One global
        landmark seen by several members enters once, from the member that knows it best. The
        landmarks are treated as independent (CCDA's model); the shared ``C_rm`` only inflates
        the distances between one member's landmarks, which makes the distance test looser."""
        ref = max(run, key=lambda c: len(submaps[c[0]].labels))[0]
        base_r_inv = inverse(self.fusion.base(ref))
        best: dict[int, tuple[float, np.ndarray, np.ndarray]] = {}
        for m, _ in run:
            member = submaps[m]
            if m == ref:
                points, covs = member.landmarks, member.landmark_covs
            else:
                rel = compose(base_r_inv, self.fusion.base(m))
                _, rel_cov = self.chain.relative(ref, m)
                R = rotation(float(rel[2]))
                J = point_transform_jacobians(float(rel[2]), member.landmarks)
                points = transform_points(rel, member.landmarks)
                covs = R @ member.landmark_covs @ R.T + J @ rel_cov @ J.transpose(0, 2, 1)
            for row in range(len(member.labels)):
                g = self.canonical(self._gid(member, row))
                spread = float(np.trace(covs[row]))
                if g not in best or spread < best[g][0]:
                    best[g] = (spread, points[row], covs[row])
        gids = np.array(list(best), dtype=np.int64)
        points = np.array([best[g][1] for g in gids.tolist()]).reshape(-1, 2)
        covs = np.array([best[g][2] for g in gids.tolist()]).reshape(-1, 2, 2)
        return RegionMap(ref, points, covs, gids, tuple(m for m, _ in run))

    def _match_loops(self, submap: Submap, submaps: Sequence[Submap], gids: np.ndarray) -> None:
        j = submap.index
        base_j = self.fusion.base(j)
        used = set(gids[gids >= 0].tolist())
        runs = self._regions(self._candidates(submap), submaps)
        accepted = 0
        for n, run in enumerate(runs):
            if self.lc.max_closures is not None and accepted >= self.lc.max_closures:
                self.counts["loop_candidates_not_matched (max_closures)"] += len(runs) - n
                break
            old = self._region_map(run, submaps)
            i = old.index
            prior_cov = dict(run)[i]
            self.counts["loop_candidates"] += 1
            prior = compose(inverse(self.fusion.base(i)), base_j)
            blind = self._blind(prior_cov)
            match, info = self.match(old, submap, None if blind else prior, prior_cov)
            if match is None and not blind and self.prior_scale > 1 and info.get("reason") == REASON_TOO_FEW:
                # the gate may have cut true pairings: again under the calibrated prior (not when
                # a clique was found and failed a later test: DLR 3.54 → 5.72 m from the batch)
                match, info = self.match(old, submap, prior, prior_cov, self.prior_scale)
            if match is None:
                self.counts["loop_rejected"] += 1
                self.counts[f"loop_rejected: {info.get('reason', 'unknown')}"] += 1
                continue
            hypothesis = LoopClosureHypothesis(i, j, match.transform, match.covariance)
            if self.lc.pcm and not self.consistency.propose(self.chain, hypothesis):
                self.counts["loop_rejected"] += 1
                self.counts["loop_rejected: inconsistent with other closures (PCM)"] += 1
                continue
            self.counts["loop_accepted"] += 1
            accepted += 1
            if "prior_d2" in info:
                self.prior_fit.add(np.array([info["prior_d2"]]), self.agreement_gate)
            if blind:
                if self.pieces.place(i, j, match.transform, self.fusion, self.next_global):
                    self.counts["relocalisations"] += 1
                base_j = self.fusion.base(j)
            self.clique_sizes.append(match.clique_size)
            self._add_edge(i, j, match.transform, match.covariance, "loop")
            self.fusion.add_loop_closure(i, j, match.transform, match.covariance)
            for a, b in match.pairs.tolist():
                g = self.canonical(int(old.gids[a]))
                if gids[b] < 0 and g not in used:
                    gids[b] = g
                    used.add(g)
                elif gids[b] >= 0 and self.canonical(gids[b]) != g:
                    self.merge(self.canonical(gids[b]), g)

    def match(self, old: "Submap | RegionMap", new: Submap, prior: np.ndarray | None, prior_cov: np.ndarray,
              search_scale: float = 1.0):
        """The configured matcher on two submaps' landmarks: ``(MapMatch or None, info)``.

        ``prior``: ``(3,)`` ``new``'s base in ``old``'s frame, with covariance ``prior_cov``
        ``(3, 3)``; ``None``: unknown, CCDA without a prior whatever the matcher. The matcher
        gates under ``search_scale × prior_cov``. A match under a prior must agree with it
        (under ``prior_cov`` itself); one of a :class:`RegionMap` of several submaps must also be
        significant: :func:`~submap_slam.association.ccda.false_alarms` (chance matches of as
        many pairings, the graph's edges as the hypotheses) at most ``ccda.max_false_alarms``.
        """
        lc = self.lc
        args = (old.landmarks, old.landmark_covs, new.landmarks, new.landmark_covs)
        if prior is None:
            return match_maps(*args, lc.ccda)
        if lc.matcher == "jcbb":
            match, info = jcbb_match_maps(*args, lc.jcbb, prior=prior, prior_cov=search_scale * prior_cov)
        else:
            match, info = match_maps(*args, lc.ccda, prior=prior, prior_cov=search_scale * prior_cov)
        if match is not None:
            # under the graph's own covariance: a wider prior let grids shifted by one lattice
            # step through (and widened itself with the closures it let in)
            info["prior_d2"] = d2 = prior_disagreement(match.transform, match.covariance, prior, prior_cov)
            if d2 > self.agreement_gate:
                return None, {**info, "reason": "disagrees with the relative-pose prior"}
            if isinstance(old, RegionMap) and len(old.members) > 1 and lc.ccda.max_false_alarms is not None:
                # pairings gathered from several small submaps: held to the a-contrario bound
                # CCDA applies without a prior, the prior-gated graph's edges as the hypotheses
                info["false_alarms"] = alarms = false_alarms(
                    len(match.pairs), max(info.get("edges", 1), 1), old.landmarks, old.landmark_covs,
                    new.landmark_covs, len(new.labels), lc.ccda.confidence)
                if alarms > lc.ccda.max_false_alarms:
                    return None, {**info, "reason": REASON_REGION_NOT_SIGNIFICANT}
        return match, info

    def merge(self, g_new: int, g_old: int) -> None:
        """Two existing global landmarks are one object: one id from now on, if the fusion strategy can express it."""
        if not self.fusion.merge_landmarks(g_new, g_old):
            self.counts["landmark_conflicts"] += 1
            return
        self._merged[g_new] = g_old
        self.counts["landmark_merges"] += 1

    def _known_loop_closures(self, submap: Submap, submaps: Sequence[Submap]) -> None:
        """Known ids: a loop closure to each older submap sharing at least ``min_shared`` landmarks,
        its transform fitted to the shared landmarks."""
        j = submap.index
        row_of = {int(lb): r for r, lb in enumerate(submap.labels.tolist())}
        # only the submaps that share enough labels (an index by label, not a scan of every submap)
        shared_with = Counter(i for lb in row_of for i in self._submaps_of.get(lb, ()) if i < j - 1)
        for lb in row_of:
            self._submaps_of.setdefault(lb, []).append(j)
        for i in sorted(i for i, n in shared_with.items() if n >= self.lc.min_shared):
            old = submaps[i]
            shared = [(r, row_of[int(lb)]) for r, lb in enumerate(old.labels.tolist()) if int(lb) in row_of]
            a, b = np.array(shared).T
            fit = fit_se2(old.landmarks[a], old.landmark_covs[a], submap.landmarks[b], submap.landmark_covs[b])
            if fit is None:
                continue
            transform, cov, _, _ = fit
            self.counts["loop_accepted"] += 1
            self._add_edge(i, j, transform, cov, "loop")
            self.fusion.add_loop_closure(i, j, transform, cov)


@dataclass(frozen=True, eq=False)
class RegionMap:
    """The landmarks of a run of consecutive old submaps in the frame of one of them
    (:meth:`SubmapMatcher._region_map`).

    Attributes:
        index: the reference submap, whose base frame the landmarks are in.
        landmarks: ``(m, 2)`` positions, m, in that frame.
        landmark_covs: ``(m, 2, 2)`` their covariances, the members' relative poses included.
        gids: ``(m,)`` canonical global ids.
        members: the submaps of the run, in index order.
    """

    index: int
    landmarks: np.ndarray
    landmark_covs: np.ndarray
    gids: np.ndarray
    members: tuple[int, ...]


def prior_disagreement(transform: np.ndarray, cov: np.ndarray, prior: np.ndarray, prior_cov: np.ndarray) -> float:
    """Squared Mahalanobis distance between a fitted relative pose ``(3,)`` (covariance ``(3, 3)``)
    and an independent prior of it ``(3,)`` (``(3, 3)``): ``δᵀ (Σ + Σ_prior)⁻¹ δ``, ``δ`` the
    difference with its heading wrapped; χ²₃ when both are right."""
    delta = np.asarray(transform, dtype=float) - np.asarray(prior, dtype=float)
    delta[2] = wrap_angle(delta[2])
    return float(delta @ np.linalg.solve(np.asarray(cov) + np.asarray(prior_cov), delta))


def _gated_assignment(points_a, covs_a, points_b, covs_b, gate: float) -> tuple[list[tuple[int, int]], np.ndarray]:
    """One-to-one pairs ``(a, b)`` minimising the summed d² among pairs with d² ≤ ``gate``, and
    their d² ``(k,)``; ``d² = Δᵀ (Σ_a + Σ_b)⁻¹ Δ`` for independent ``a`` and ``b`` (points
    ``(n, 2)``, covariances ``(n, 2, 2)``)."""
    delta = points_a[:, None, :] - points_b[None, :, :]
    S = covs_a[:, None] + covs_b[None, :]
    d2 = np.einsum("abi,abi->ab", delta, np.linalg.solve(S, delta[..., None])[..., 0])
    cost = np.where(d2 <= gate, d2, 1e12)
    rows, cols = linear_sum_assignment(cost)
    ok = cost[rows, cols] < 1e12
    return list(zip(rows[ok].tolist(), cols[ok].tolist())), d2[rows[ok], cols[ok]]
