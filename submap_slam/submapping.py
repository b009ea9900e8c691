"""Submap SLAM: local EKF-SLAM submaps fused globally by a GTSAM factor graph.

The method ``submap``. Each local submap is the plain EKF-SLAM filter
(:class:`~submap_slam.estimators.EKFSlamEstimator`) run in its own base frame, from the origin
with zero covariance; it is closed by a :class:`~submap_slam.submap.ClosingPolicy`, so every
local step costs O(1) in the size of the whole map. A closed submap is fused into the global
graph (variables: the submap bases ``B_i``; in ``joint`` mode also the global landmarks):

- ``pose_graph`` (ATLAS / Hierarchical SLAM): a ``BetweenFactorPose2(B_i, B_{i+1})`` with the
  submap's end pose and its marginal covariance; loop closures add relative-pose factors
  between matched submaps, under a robust kernel.
- ``joint`` (submap joining): one factor per submap over ``(B_i, B_{i+1}, its landmarks)``
  whose measurement is the submap's whole estimate with its full covariance
  (:func:`~submap_slam.fusion.factors.submap_factor`); a landmark matched across submaps is one
  variable. This reaches the full-batch optimum when linearisation is good.

Association between submaps: known ids, or (any other mode) gated matching with the next submap
under the exact chain prior, and CCDA (or JCBB) against older submaps whose footprints may overlap
within the uncertainty of their relative pose, composed along the submap graph (networkx).
"""

from __future__ import annotations

import time
import warnings
from collections import Counter
from typing import Any, ClassVar, Literal

import gtsam
import networkx as nx
import numpy as np
from pydantic import BaseModel, ConfigDict, Field
from scipy.optimize import linear_sum_assignment
from scipy.stats import chi2

from .association.ccda import CCDAConfig, fit_se2, match_maps
from .association.jcbb import JCBBMatchConfig, jcbb_match_maps
from .association.pcm import LoopClosureHypothesis, PairwiseConsistency, SubmapChain
from .estimators import EKFConfig, EKFSlamEstimator, Estimator, EstimatorSetup, LandmarkMap
from .fusion.conversions import (
    base_key,
    from_pose2,
    gaussian,
    landmark_key,
    pose_cov_body_to_world,
    pose_cov_world_to_body,
    robust,
    to_pose2,
)
from .fusion.factors import submap_factor
from .fusion.graph import IncrementalGraph
from .fusion.smoothing import SmoothedSubmap, refine_submap, smooth_submap
from .geometry import compose, compose_jacobians, inverse, inverse_jacobian, transform_points
from .relocalisation import LostDetector, RelocalisationConfig, break_covariance
from .submap import ClosingPolicy, Submap

__all__ = ["LoopClosureConfig", "SubmapConfig", "SubmapEstimator"]


class LoopClosureConfig(BaseModel):
    """Association between submaps.

    Attributes:
        enabled: look for loop closures at all.
        candidate_sigmas: an older submap is a candidate when its landmark footprint (a circle)
            comes within this many standard deviations of the new one's, the deviation being
            that of the relative pose composed along the submap graph.
        robust_kernel: kernel of the loop-closure factors in ``pose_graph`` mode.
        kernel_threshold: its width, in whitened units (σ).
        min_shared: landmarks two non-consecutive submaps must share (known association,
            ``pose_graph``) for a loop-closure factor.
        consecutive_confidence: χ²₂ gate when matching the landmarks of consecutive submaps (``nn``).
        matcher: how an older submap is matched (``nn``): ``ccda`` (maximum clique of
            pairwise-consistent pairings; its relative pose may be unknown) or ``jcbb`` (joint
            compatibility branch and bound under the relative-pose prior from the submap graph).
        ccda: settings of the CCDA matcher.
        jcbb: settings of the JCBB matcher.
        pcm: protect the global graph from loop closures that passed CCDA but are wrong
            (aliased places): a closure is fused only if it belongs to a maximum clique of
            mutually consistent closures (:mod:`~submap_slam.association.pcm`; ``nn`` mode).
        pcm_confidence: χ²₃ confidence of the pairwise cycle test.
        pcm_window: each new closure is compared with this many closures proposed before it.
    """

    model_config = ConfigDict(extra="forbid")

    enabled: bool = True
    candidate_sigmas: float = Field(3.0, gt=0)
    robust_kernel: Literal["huber", "cauchy", "dcs", "gm"] | None = "huber"
    kernel_threshold: float = Field(1.345, gt=0)
    min_shared: int = Field(3, ge=2)
    consecutive_confidence: float = Field(0.999, gt=0, lt=1)
    matcher: Literal["ccda", "jcbb"] = "ccda"
    ccda: CCDAConfig = Field(default_factory=CCDAConfig)
    jcbb: JCBBMatchConfig = Field(default_factory=JCBBMatchConfig)
    pcm: bool = True
    pcm_confidence: float = Field(0.999, gt=0, lt=1)
    pcm_window: int = Field(30, ge=1)


class SubmapConfig(BaseModel):
    """Configuration of submap SLAM.

    Attributes:
        local: the local EKF (its ``association.mode`` is also the mode between submaps).
        closing: when a submap is closed.
        fusion: ``joint`` (submap joining with global landmarks) or ``pose_graph``.
        solver: ``isam2`` feeds only the new factors at each global solve; ``lm`` re-solves in batch.
        update_every: closures between global solves (``1``: at every closure). In ``joint`` mode
            on a map revisited everywhere, an iSAM2 update re-eliminates a fixed share of the
            graph (35–40 % of the variables at every closure on a 2000-landmark lattice world),
            so its cost grows with the map; solving every ``k`` closures divides that cost by
            about ``k``. In between, a new base is its predecessor composed with the
            submap's end pose, and matching uses those estimates.
        refine_submaps: close each submap with a batch solve of its own odometry and detections
            (:func:`~submap_slam.fusion.smoothing.refine_submap`, pose 0 fixed) started from the
            EKF's estimate, and fuse that instead of the filtered state: the EKF linearises each
            step once, at a filtered state. I-SLSJF 535 (one submap): landmark RMSE 0.33 m
            filtered, 0.304 m refined (= batch); two-lap toolbox world, 6 seeds: ATE 0.98–1.015×
            the batch optimum filtered, 0.995–1.003× refined. Costs one small
            Levenberg–Marquardt solve per submap.
        final_batch: a batch Levenberg–Marquardt solve of the whole graph in ``finalize``.
        covariances: compute global covariances (GTSAM marginals) in ``finalize``.
        smooth_paths: in ``finalize``, re-solve each submap's path given the information of all
            other submaps (:mod:`~submap_slam.fusion.smoothing`); otherwise the path is the
            filtered local path composed with the optimised base. Needs ``covariances``.
        loop_closure: association between submaps.
        relocalisation: noticing a kidnap and putting the map back together
            (:mod:`~submap_slam.relocalisation`; unknown association only).
    """

    model_config = ConfigDict(extra="forbid")

    local: EKFConfig = Field(default_factory=EKFConfig)
    closing: ClosingPolicy = Field(default_factory=ClosingPolicy)
    fusion: Literal["joint", "pose_graph"] = "joint"
    solver: Literal["isam2", "lm"] = "isam2"
    update_every: int = Field(1, ge=1)
    refine_submaps: bool = True
    final_batch: bool = True
    covariances: bool = True
    smooth_paths: bool = True
    loop_closure: LoopClosureConfig = Field(default_factory=LoopClosureConfig)
    relocalisation: RelocalisationConfig = Field(default_factory=RelocalisationConfig)


def _compose_many(base: np.ndarray, base_cov: np.ndarray, poses: np.ndarray, covs: np.ndarray):
    """``base ⊕ poses`` ``(k, 3)`` and covariances ``J_B Σ_B J_Bᵀ + J_p Σ_p J_pᵀ`` (independent)."""
    world = compose(base, poses)
    c, s = np.cos(base[2]), np.sin(base[2])
    k = len(poses)
    J_B = np.tile(np.eye(3), (k, 1, 1))
    J_B[:, 0, 2] = -s * poses[:, 0] - c * poses[:, 1]
    J_B[:, 1, 2] = c * poses[:, 0] - s * poses[:, 1]
    J_p = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    world_covs = J_B @ base_cov @ np.swapaxes(J_B, 1, 2) + J_p @ covs @ J_p.T
    return world, world_covs


class SubmapEstimator(Estimator):
    """Local EKF-SLAM submaps fused by GTSAM (see the module docstring)."""

    name = "submap"
    Config = SubmapConfig
    association_path: ClassVar[tuple[str, ...]] = ("local", "association")

    def __init__(self, setup: EstimatorSetup, config=None):
        super().__init__(setup, config)
        self.known = self.config.local.association.mode == "known"
        self.graph = IncrementalGraph(self.config.solver)
        prior_cov = np.asarray(setup.initial_cov, dtype=float)
        prior_noise = gtsam.noiseModel.Isotropic.Sigma(3, 1e-6) if not prior_cov.any() else gaussian(prior_cov)
        self.graph.add(gtsam.PriorFactorPose2(base_key(0), to_pose2(setup.initial_pose), prior_noise))
        self.graph.insert(base_key(0), to_pose2(setup.initial_pose))
        self.submaps: list[Submap] = []
        self.submap_graph = nx.Graph()
        self.submap_graph.add_node(0)
        self.chain = SubmapChain()
        lc = self.config.loop_closure
        self.consistency = PairwiseConsistency(float(chi2.ppf(lc.pcm_confidence, 3)), lc.pcm_window)
        self._global_of: dict[int, int] = {}  # local label → global landmark id
        self._merged: dict[int, int] = {}  # global id merged into another (joint, nn)
        self._next_global = 0
        self._label_offset = 0
        self._pose_count = 0
        self._footprints: list[tuple[np.ndarray, float]] = []  # (centre in base frame, radius)
        self.counts: Counter = Counter()
        self.clique_sizes: list[int] = []
        self.timing = {"matching": 0.0, "fusion": 0.0, "finalize": 0.0}
        self._marginals: dict[str, Any] | None = None
        self._paths: list[tuple[list, list]] = []  # per submap: relative motions, detections
        self._own_factors: list[gtsam.NonlinearFactor] = []  # per submap: the factor it added
        self._smoothed: list[SmoothedSubmap] | None = None
        watch = self.config.relocalisation.enabled and not self.known
        self._lost = LostDetector(self.config.relocalisation, setup.sensor) if watch else None
        self._breaking = False  # the submap being closed ends at a kidnap
        self._broken: set[int] = set()  # submaps whose end pose is unknown relative to the next base
        self._open_breaks: list[tuple[int, int]] = []  # (first base, first global id) of unanchored pieces
        self._new_local()

    @property
    def sees_landmark_ids(self) -> bool:
        return self.known

    # ----------------------------------------------------------------- local mapping
    def _new_local(self) -> None:
        setup = EstimatorSetup(self.setup.motion, self.setup.sensor, np.zeros(3), np.zeros((3, 3)))
        self.local = EKFSlamEstimator(setup, self.config.local)
        self._local_steps: list[tuple[np.ndarray, np.ndarray]] = []
        self._local_detections: list[tuple[int, np.ndarray, np.ndarray]] = []
        self._first_pose = self._pose_count
        self._steps = 0
        self._distance = 0.0

    def process(self, step):
        before = self.local.ekf.x[:2].copy()
        if self._lost is not None:
            self._lost.before(self.local)
        labels = self.local.process(step)
        if self.config.smooth_paths or self.config.refine_submaps:
            self._record(step, labels)
        self._pose_count += 1
        self._steps += 1
        self._distance += float(np.hypot(*(self.local.ekf.x[:2] - before)))
        lost = self._lost is not None and self._lost.after(self.local, labels, len(step.observations), self._steps - 1)
        if not self.known:
            labels = np.where(labels >= 0, labels + self._label_offset, -1)
        if lost:
            self._break_at_kidnap()
        elif (self.config.closing.should_close(self.local.ekf.num_landmarks, self._steps, self._distance)
              and not (self._lost is not None and self._lost.suspicious)):  # at most lost_scans scans late
            self._close_submap()
        return labels

    def _break_at_kidnap(self) -> None:
        """The robot is lost: drop what the local map learnt since the streak of unmatched scans
        began (landmarks, and the detections kept for the refinement and smoothing), make the
        motion of that scan's step unknown, and close the submap there."""
        lost = self._lost
        ekf = self.local.ekf
        ekf.remove(np.flatnonzero(~np.isin(ekf.labels, lost.streak_labels)))
        if lost.streak_step < len(self._local_steps):
            delta, _ = self._local_steps[lost.streak_step]
            self._local_steps[lost.streak_step] = (delta, break_covariance())
        # detections from the new place matched an old landmark only by chance: forget them
        self._local_detections = [d for d in self._local_detections if d[0] <= lost.streak_step]
        self.counts["kidnaps_detected"] += 1
        lost.reset()
        self._breaking = True
        self._close_submap()
        self._breaking = False

    def _record(self, step, labels: np.ndarray) -> None:
        """Keep what :meth:`_smooth` needs: the step as a relative pose, and the used detections
        with their (local, not yet global) labels."""
        motion = self.setup.motion
        Q = step.control_cov if step.control_cov is not None else motion.noise_cov(step.control, step.dt)
        self._local_steps.append(motion.relative_motion(step.control, step.dt, Q))
        used = np.flatnonzero(labels >= 0)
        if len(used):
            z = np.column_stack([step.observations.range[used], step.observations.bearing[used]])
            label = labels[used] if self.known else labels[used] + self._label_offset
            self._local_detections.append((len(self._local_steps), z, label))

    def _close_submap(self) -> None:
        local = self.local
        local.drop_provisional()
        ekf = local.ekf
        labels = ekf.labels.copy() if self.known else ekf.labels + self._label_offset
        poses, covs = local.trajectory()
        submap = Submap(len(self.submaps), self._first_pose, ekf.x.copy(), ekf.P.copy(), labels, poses, covs)
        if self.config.refine_submaps:
            submap = self._refined(submap)
        if self._breaking:  # nothing is known about where the robot went
            cov = submap.cov.copy()
            cov[:3, :] = 0.0
            cov[:, :3] = 0.0
            cov[:3, :3] = break_covariance()
            submap = Submap(submap.index, submap.first_pose, submap.state, cov, submap.labels, submap.poses, submap.pose_covs)
            self._broken.add(submap.index)
        for key in ("matched", "new", "rejected", "pruned", "failed_updates"):
            self.counts[f"local_{key}"] += local.counts[key]
        self.invalid_observations += local.invalid_observations
        if not self.known:
            self._label_offset += local.labels_issued
        self.submaps.append(submap)
        self._paths.append((self._local_steps, self._local_detections))
        t0 = time.perf_counter()
        self._fuse(submap)
        self.timing["fusion"] += time.perf_counter() - t0
        self._new_local()

    def _refined(self, submap: Submap) -> Submap:
        """``submap`` with its state, covariance and path from the batch solve of its own data
        (unchanged, with a warning recorded, when that problem is ill-posed)."""
        known = set(submap.labels.tolist())
        detections = []
        for t, z, label in self._local_detections:
            keep = np.array([lb in known for lb in label.tolist()], dtype=bool)  # provisional ones were dropped
            if keep.any():
                detections.append((t, z[keep], label[keep]))
        self._local_detections = detections
        try:
            # with smoothing, the path's covariances are recomputed in finalize: keep the filter's until then
            refined = refine_submap(self._local_steps, detections, self.setup.sensor, submap.poses, submap.labels,
                                    submap.landmarks, pose_covariances=not self.config.smooth_paths)
        except RuntimeError as e:
            self.graph.warnings.append(f"submap {submap.index}: not refined, local problem ill-posed ({str(e).strip()[:80]})")
            self.counts["unrefined_submaps"] += 1
            return submap
        pose_covs = submap.pose_covs if refined.pose_covs is None else refined.pose_covs
        return Submap(submap.index, submap.first_pose, refined.state, refined.cov, submap.labels, refined.poses, pose_covs)

    # ----------------------------------------------------------------- fusion
    def _base(self, i: int) -> np.ndarray:
        return from_pose2(self.graph.estimate.atPose2(base_key(i)))

    def _fuse(self, submap: Submap) -> None:
        j = submap.index
        lm = submap.landmarks
        centre = lm.mean(axis=0) if len(lm) else np.zeros(2)
        radius = float(np.max(np.hypot(*(lm - centre).T))) if len(lm) else 0.0
        self._footprints.append((centre, radius))
        t0 = time.perf_counter()
        gids = self._global_ids(submap)
        self.timing["matching"] += time.perf_counter() - t0
        base = self._base(j)  # after matching: a relocalisation may have moved it
        if j in self._broken:
            self._open_breaks.append((j + 1, self._next_global))
        self.graph.insert(base_key(j + 1), to_pose2(compose(base, submap.end_pose)))
        self.submap_graph.add_edge(j, j + 1, rel=submap.end_pose, cov=submap.end_cov, kind="sequential")
        self.chain.append(submap.end_pose, submap.end_cov)
        if self.config.fusion == "joint":
            for g, xy in zip(gids.tolist(), transform_points(base, lm)):
                if not self.graph.exists(landmark_key(g)):
                    self.graph.insert(landmark_key(g), xy)
            keys = [landmark_key(g) for g in gids.tolist()]
            factor = submap_factor(base_key(j), base_key(j + 1), keys, submap.state, submap.cov)
        else:
            noise = gaussian(pose_cov_world_to_body(submap.end_pose[2], submap.end_cov))
            factor = gtsam.BetweenFactorPose2(base_key(j), base_key(j + 1), to_pose2(submap.end_pose), noise)
        self.graph.add(factor)
        self._own_factors.append(factor)
        if (j + 1) % self.config.update_every == 0:
            self.graph.update()

    def _global_ids(self, submap: Submap) -> np.ndarray:
        """Global landmark ids of the new submap's landmarks; adds loop-closure constraints."""
        if self.known:
            for label in submap.labels.tolist():
                self._global_of[label] = label
            if self.config.fusion == "pose_graph" and self.config.loop_closure.enabled:
                self._known_loop_closures(submap)
            return submap.labels.copy()
        gids = np.full(len(submap.labels), -1, dtype=np.int64)
        if submap.index > 0 and submap.index - 1 not in self._broken:
            self._match_consecutive(self.submaps[submap.index - 1], submap, gids)
        if self.config.loop_closure.enabled:
            self._match_loops(submap, gids)
        fresh = gids < 0
        gids[fresh] = np.arange(self._next_global, self._next_global + np.count_nonzero(fresh))
        self._next_global += int(np.count_nonzero(fresh))
        for label, g in zip(submap.labels.tolist(), gids.tolist()):
            self._global_of[label] = g
        return gids

    def _gid(self, submap: Submap, row: int) -> int:
        return self._global_of[int(submap.labels[row])]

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
        gate = chi2.ppf(self.config.loop_closure.consecutive_confidence, 2)
        pairs = _gated_assignment(predicted, covs, submap.landmarks, submap.landmark_covs, gate)
        for a, b in pairs:
            gids[b] = self._gid(previous, a)
        self.counts["consecutive_matches"] += len(pairs)

    def _relative_priors(self, j: int) -> dict[int, tuple[np.ndarray, np.ndarray]]:
        """Pose of every base in base ``j``'s frame with its covariance, composed along the
        cheapest path of the submap graph (edge cost: trace of the edge covariance)."""
        for u, v, data in self.submap_graph.edges(data=True):
            data.setdefault("weight", float(np.trace(data["cov"])))
        _, paths = nx.single_source_dijkstra(self.submap_graph, j, weight="weight")
        priors = {j: (np.zeros(3), np.zeros((3, 3)))}
        for node in sorted(paths, key=lambda n: len(paths[n])):
            path = paths[node]
            if len(path) < 2:
                continue
            parent = path[-2]
            mean, cov = priors[parent]
            edge = self.submap_graph.edges[parent, node]
            rel, rel_cov = edge["rel"], edge["cov"]
            if parent > node:  # stored as the pose of the higher base in the lower one's frame
                J = inverse_jacobian(rel)
                rel, rel_cov = inverse(rel), J @ rel_cov @ J.T
            J_a, J_b = compose_jacobians(mean, rel)
            priors[node] = (compose(mean, rel), J_a @ cov @ J_a.T + J_b @ rel_cov @ J_b.T)
        return priors

    def _candidates(self, submap: Submap) -> list[tuple[int, np.ndarray]]:
        """Older submaps (not the previous one) whose footprints may overlap the new one's."""
        j = submap.index
        if j < 2 or len(submap.labels) < self._min_matched():
            return []
        priors = self._relative_priors(j)
        centre_j, radius_j = self._footprints[j]
        out = []
        for i in range(j - 1):
            centre_i, radius_i = self._footprints[i]
            if len(self.submaps[i].labels) < self._min_matched():
                continue
            mean, cov = priors[i]  # pose of B_i in B_j's frame
            J_a, _ = compose_jacobians(mean, np.array([*centre_i, 0.0]))
            spread = J_a[:2] @ cov @ J_a[:2].T
            sigma = float(np.sqrt(np.linalg.eigvalsh(spread)[-1]))
            gap = np.hypot(*(transform_points(mean, centre_i) - centre_j)) - radius_i - radius_j
            if gap <= self.config.loop_closure.candidate_sigmas * sigma:
                J = inverse_jacobian(mean)
                out.append((i, J @ cov @ J.T))  # covariance of B_j in B_i's frame
        return out

    def _match_loops(self, submap: Submap, gids: np.ndarray) -> None:
        j = submap.index
        base_j = self._base(j)
        used = set(gids[gids >= 0].tolist())
        for i, prior_cov in self._candidates(submap):
            self.counts["loop_candidates"] += 1
            old = self.submaps[i]
            prior = compose(inverse(self._base(i)), base_j)
            blind = np.sqrt(np.linalg.eigvalsh(prior_cov[:2, :2])[-1]) > self.config.relocalisation.no_prior_sigma
            match, info = self._match(old, submap, None if blind else prior, prior_cov)
            if match is None:
                self.counts["loop_rejected"] += 1
                self.counts[f"loop_rejected: {info.get('reason', 'unknown')}"] += 1
                continue
            hypothesis = LoopClosureHypothesis(i, j, match.transform, match.covariance)
            if self.config.loop_closure.pcm and not self.consistency.propose(self.chain, hypothesis):
                self.counts["loop_rejected"] += 1
                self.counts["loop_rejected: inconsistent with other closures (PCM)"] += 1
                continue
            self.counts["loop_accepted"] += 1
            if blind:
                self._relocalise(i, j, match.transform)
                base_j = self._base(j)
            self.clique_sizes.append(match.clique_size)
            self.submap_graph.add_edge(i, j, rel=match.transform, cov=match.covariance, kind="loop")
            if self.config.fusion == "pose_graph":
                self._add_loop_factor(i, j, match.transform, match.covariance)
            for a, b in match.pairs.tolist():
                g = self._canonical(self._gid(old, a))
                if gids[b] < 0 and g not in used:
                    gids[b] = g
                    used.add(g)
                elif gids[b] >= 0 and self._canonical(gids[b]) != g:
                    self._merge(self._canonical(gids[b]), g)

    def _relocalise(self, i: int, j: int, transform: np.ndarray) -> None:
        """A closure found without a prior ties submap ``j`` to submap ``i`` across a kidnap:
        move the unanchored piece of map that holds ``j`` (its bases, and its landmarks in
        ``joint`` mode) rigidly so that ``B_j = B_i ⊕ transform``."""
        pieces = [(b, g) for b, g in self._open_breaks if i < b <= j]
        if not pieces:
            return
        first_base, first_gid = max(pieces)
        self._open_breaks.remove((first_base, first_gid))
        correction = compose(compose(self._base(i), transform), inverse(self._base(j)))
        moved: dict[int, Any] = {base_key(b): to_pose2(compose(correction, self._base(b))) for b in range(first_base, j + 1)}
        if self.config.fusion == "joint":
            for g in range(first_gid, self._next_global):
                if self.graph.exists(landmark_key(g)):
                    xy = self.graph.estimate.atPoint2(landmark_key(g))
                    moved[landmark_key(g)] = transform_points(correction, np.asarray(xy)[None])[0]
        self.graph.reset_estimate(moved)
        self.counts["relocalisations"] += 1

    def _match(self, old: Submap, new: Submap, prior: np.ndarray | None, prior_cov: np.ndarray):
        """The configured matcher on two submaps' landmarks; ``prior``: ``new``'s base in ``old``'s
        frame (``None``: unknown, CCDA without a prior whatever the matcher)."""
        lc = self.config.loop_closure
        args = (old.landmarks, old.landmark_covs, new.landmarks, new.landmark_covs)
        if prior is None:
            return match_maps(*args, lc.ccda)
        if lc.matcher == "jcbb":
            return jcbb_match_maps(*args, lc.jcbb, prior=prior, prior_cov=prior_cov)
        return match_maps(*args, lc.ccda, prior=prior, prior_cov=prior_cov)

    def _min_matched(self) -> int:
        lc = self.config.loop_closure
        return lc.jcbb.min_pairings if lc.matcher == "jcbb" else lc.ccda.min_clique

    def _canonical(self, g: int) -> int:
        while g in self._merged:
            g = self._merged[g]
        return g

    def _merge(self, g_new: int, g_old: int) -> None:
        """Two existing global landmarks are one object: one label from now on, and in ``joint``
        mode a stiff equality factor between their variables."""
        if self.config.fusion == "pose_graph":
            self._merged[g_new] = g_old
            self.counts["landmark_merges"] += 1
            return
        if not (self.graph.exists(landmark_key(g_new)) and self.graph.exists(landmark_key(g_old))):
            self.counts["landmark_conflicts"] += 1
            return
        noise = gtsam.noiseModel.Isotropic.Sigma(2, 1e-3)
        self.graph.add(gtsam.BetweenFactorPoint2(landmark_key(g_old), landmark_key(g_new), np.zeros(2), noise))
        self._merged[g_new] = g_old
        self.counts["landmark_merges"] += 1

    def _add_loop_factor(self, i: int, j: int, transform: np.ndarray, cov: np.ndarray) -> None:
        lc = self.config.loop_closure
        noise = robust(gaussian(pose_cov_world_to_body(transform[2], cov)), lc.robust_kernel, lc.kernel_threshold)
        self.graph.add(gtsam.BetweenFactorPose2(base_key(i), base_key(j), to_pose2(transform), noise))

    def _known_loop_closures(self, submap: Submap) -> None:
        """Pose graph with known ids: a relative-pose factor to each older submap sharing landmarks."""
        j = submap.index
        row_of = {int(lb): r for r, lb in enumerate(submap.labels.tolist())}
        for i in range(j - 1):
            old = self.submaps[i]
            shared = [(r, row_of[int(lb)]) for r, lb in enumerate(old.labels.tolist()) if int(lb) in row_of]
            if len(shared) < self.config.loop_closure.min_shared:
                continue
            a, b = np.array(shared).T
            fit = fit_se2(old.landmarks[a], old.landmark_covs[a], submap.landmarks[b], submap.landmark_covs[b])
            if fit is None:
                continue
            transform, cov, _, _ = fit
            self.counts["loop_accepted"] += 1
            self.submap_graph.add_edge(i, j, rel=transform, cov=cov, kind="loop")
            self._add_loop_factor(i, j, transform, cov)

    # ----------------------------------------------------------------- results
    def finalize(self) -> None:
        if self._steps > 0:
            self._close_submap()
        t0 = time.perf_counter()
        if self.config.final_batch:
            self.batch_stats = self.graph.optimize_batch()
        else:
            self.graph.update()
        joints = self.graph.joint_covariances([list(f.keys()) for f in self._own_factors]) if self.config.covariances else None
        if joints is not None:
            self._marginals = self._global_covariances(joints)
        elif self.config.covariances:
            warnings.warn(f"submap SLAM: {self.graph.warnings[-1]}; base covariances are composed along the "
                          "submap graph instead, landmark covariances are not available", RuntimeWarning, stacklevel=2)
            self._marginals = {"bases": self._chain_base_covariances(), "landmarks": {}}
        if joints is not None and self.config.smooth_paths:
            self._smoothed = [self._smooth(s, joint) for s, joint in zip(self.submaps, self._marginals["joint"])]
        self.timing["finalize"] = time.perf_counter() - t0

    def _smooth(self, submap: Submap, joint_cov: np.ndarray) -> SmoothedSubmap:
        """Re-solve the submap's path and landmarks with the information of all other submaps as a prior.

        ``joint_cov``: the global joint marginal covariance of the submap factor's variables.
        """
        j = submap.index
        estimate = self.graph.estimate
        steps, detections = self._paths[j]
        factor = self._own_factors[j]
        keys = list(factor.keys())
        joint = np.linalg.inv(joint_cov)
        own = factor.linearize(estimate).information()
        gid = {label: self._global_of[label] for label in submap.labels.tolist()}  # as in its factor
        base = self._base(j)
        if self.config.fusion == "joint":
            landmarks = {g: estimate.atPoint2(landmark_key(g)) for g in gid.values()}
        else:
            landmarks = dict(zip((gid[lb] for lb in submap.labels.tolist()), transform_points(base, submap.landmarks)))
        seen = [(t, z[keep], np.array([gid[lb] for lb in label[keep].tolist()], dtype=np.int64))
                for t, z, label in detections
                if (keep := np.array([lb in gid for lb in label.tolist()], dtype=bool)).any()]
        start, _ = _compose_many(base, np.zeros((3, 3)), submap.poses, submap.pose_covs)
        try:
            return smooth_submap(submap.first_pose, start, steps, seen, self.setup.sensor, landmarks,
                                 keys, estimate, joint - own)
        except RuntimeError as e:  # an ill-posed local problem (IndeterminantLinearSystem)
            self.graph.warnings.append(f"submap {j}: path not smoothed, local problem ill-posed ({str(e).strip()[:80]})")
            self.counts["unsmoothed_submaps"] += 1
            poses, covs = _compose_many(base, self._base_cov_or_zero(j), submap.poses, submap.pose_covs)
            return SmoothedSubmap(poses, covs, np.zeros(0, np.int64), np.zeros((0, 2)), np.zeros((0, 2, 2)))

    def _chain_base_covariances(self) -> dict[int, np.ndarray]:
        """World covariances of the bases composed from the start along the submap graph."""
        start, start_cov = np.asarray(self.setup.initial_pose, float), np.asarray(self.setup.initial_cov, float)
        out = {}
        for i, (rel, rel_cov) in self._relative_priors(0).items():
            J_a, J_b = compose_jacobians(start, rel)
            out[i] = J_a @ start_cov @ J_a.T + J_b @ rel_cov @ J_b.T
        return out

    def _global_covariances(self, joints: list[np.ndarray]) -> dict[str, Any]:
        """Base and landmark covariances (world frame) from ``joints``, the joint marginal
        covariance of each submap factor's variables (GTSAM tangent coordinates), kept too."""
        bases: dict[int, np.ndarray] = {}
        landmarks: dict[int, np.ndarray] = {}
        for submap, factor, cov in zip(self.submaps, self._own_factors, joints):
            keys = list(factor.keys())
            for n, i in enumerate((submap.index, submap.index + 1)):
                bases.setdefault(i, pose_cov_body_to_world(self._base(i)[2], cov[3 * n : 3 * n + 3, 3 * n : 3 * n + 3]))
            for n, key in enumerate(keys[2:]):
                r = 6 + 2 * n
                landmarks.setdefault(gtsam.Symbol(key).index(), cov[r : r + 2, r : r + 2])
        if not self.submaps:
            bases[0] = np.asarray(self.setup.initial_cov, dtype=float)
        return {"bases": bases, "landmarks": landmarks, "joint": joints}

    def _base_cov(self, i: int) -> np.ndarray:
        if self._marginals is not None:
            return self._marginals["bases"][i]
        return np.full((3, 3), np.nan)

    def current_pose(self):
        base = self._base(len(self.submaps))
        pose, cov = self.local.current_pose()
        world, covs = _compose_many(base, self._base_cov_or_zero(len(self.submaps)), pose[None], cov[None])
        return world[0], covs[0]

    def _base_cov_or_zero(self, i: int) -> np.ndarray:
        cov = self._base_cov(i)
        return np.zeros((3, 3)) if np.isnan(cov).any() else cov

    def trajectory(self):
        poses = [np.asarray(self.setup.initial_pose, dtype=float)[None]]
        covs = [np.asarray(self.setup.initial_cov, dtype=float)[None]]
        pieces = [(s.index, s.poses, s.pose_covs) for s in self.submaps]
        if self._steps > 0:
            local_poses, local_covs = self.local.trajectory()
            pieces.append((len(self.submaps), local_poses, local_covs))
        for i, local_poses, local_covs in pieces:
            if self._smoothed is not None and i < len(self._smoothed):
                world, world_covs = self._smoothed[i].poses[1:], self._smoothed[i].pose_covs[1:]
            else:
                world, world_covs = _compose_many(self._base(i), self._base_cov(i), local_poses[1:], local_covs[1:])
            poses.append(world)
            covs.append(world_covs)
        return np.concatenate(poses), np.concatenate(covs)

    def landmark_map(self) -> LandmarkMap:
        """The global map: in ``joint`` mode the global estimate of the landmarks (the smoothed
        paths are solved with them held there, so map and paths are one solution) with their
        joint marginals. In ``pose_graph`` mode each submap's copies of a landmark fused by
        their information; after :meth:`finalize` with ``smooth_paths``, the copies of the
        smoothed solves (two-lap toolbox world, 6 seeds: landmark RMSE 1.34–1.83× the batch
        optimum's, against 1.55–2.0× from the filtered copies; both overconfident)."""
        fused = self._fused_map()
        if self._smoothed is None or self.config.fusion == "joint":
            return fused
        copies = ((self._canonical(g), p, c) for s in self._smoothed
                  for g, p, c in zip(s.landmark_ids.tolist(), s.landmarks, s.landmark_covs))
        return _information_fusion(copies, fused)

    def _fused_map(self) -> LandmarkMap:
        if self.config.fusion == "joint":
            gids = sorted({self._canonical(g) for g in self._global_of.values()})
            xy = np.array([self.graph.estimate.atPoint2(landmark_key(g)) for g in gids]).reshape(-1, 2)
            if self._marginals is not None and self._marginals["landmarks"]:
                cov = np.array([self._marginals["landmarks"][g] for g in gids]).reshape(-1, 2, 2)
            else:
                cov = np.full((len(gids), 2, 2), np.nan)
            return LandmarkMap(np.array(gids, dtype=np.int64), xy, cov)
        return self._fused_pose_graph_map()

    def _fused_pose_graph_map(self) -> LandmarkMap:
        """Pose-graph mode: each submap's landmarks moved by its base; copies of one global
        landmark fused by their information (their correlation is ignored)."""
        copies = []
        for s in self.submaps:
            base, base_cov = self._base(s.index), self._base_cov_or_zero(s.index)
            c, sn = np.cos(base[2]), np.sin(base[2])
            R = np.array([[c, -sn], [sn, c]])
            for row, label in enumerate(s.labels.tolist()):
                p = s.landmarks[row]
                J_B, _ = compose_jacobians(base, np.array([*p, 0.0]))
                cov = R @ s.landmark_covs[row] @ R.T + J_B[:2] @ base_cov @ J_B[:2].T
                copies.append((self._canonical(self._global_of[label]), transform_points(base, p), cov))
        return _information_fusion(copies)

    def final_labels(self, labels: np.ndarray) -> np.ndarray:
        if self.known:
            return labels
        lookup = self._global_of
        return np.array([self._canonical(lookup[lb]) if lb in lookup else -1 for lb in labels.tolist()], dtype=np.int64)

    def diagnostics(self):
        d = super().diagnostics()
        d.update({k: int(v) for k, v in self.counts.items()})
        d["submaps"] = len(self.submaps)
        d["clique_sizes"] = np.array(self.clique_sizes, dtype=np.int64)
        d.update({f"time_{k}": v for k, v in self.timing.items()})
        d["warnings"] = "; ".join(self.graph.warnings)
        for key, value in getattr(self, "batch_stats", {}).items():
            d[f"batch_{key}"] = value
        d["submap_bases"], _ = self.submap_frames()
        loops = [(u, v, data["rel"]) for u, v, data in self.submap_graph.edges(data=True) if data["kind"] == "loop"]
        d["loop_edges"] = np.array([(u, v) for u, v, _ in loops], dtype=np.int64).reshape(-1, 2)
        d["loop_transforms"] = np.array([rel for _, _, rel in loops], dtype=float).reshape(-1, 3)
        d["submap_first_poses"] = np.array([s.first_pose for s in self.submaps], dtype=np.int64)
        if self.config.loop_closure.pcm:  # every closure the matcher proposed, before the consistency check
            proposals = [(h.i, h.j, np.asarray(h.transform, dtype=float)) for h in self.consistency.hypotheses]
        else:
            proposals = loops
        d["loop_proposals"] = len(proposals)
        d["loop_proposal_edges"] = np.array([(u, v) for u, v, _ in proposals], dtype=np.int64).reshape(-1, 2)
        d["loop_proposal_transforms"] = np.array([rel for _, _, rel in proposals], dtype=float).reshape(-1, 3)
        return d

    def submap_frames(self) -> tuple[np.ndarray, list[tuple[int, int, str]]]:
        """Optimised bases ``(n + 1, 3)`` in the world frame, and the submap graph's edges
        ``(i, j, "sequential" | "loop")`` — for plots of submap frames and loop closures."""
        bases = np.array([self._base(i) for i in range(len(self.submaps) + 1)])
        edges = [(u, v, data["kind"]) for u, v, data in self.submap_graph.edges(data=True)]
        return bases, edges


def _information_fusion(copies, fallback: LandmarkMap | None = None) -> LandmarkMap:
    """Fuse copies ``(global id, xy (2,), cov (2, 2))`` of landmarks by their information
    (their correlation ignored); landmarks of ``fallback`` without a copy are kept as they are."""
    info: dict[int, np.ndarray] = {}
    vec: dict[int, np.ndarray] = {}
    for g, xy, cov in copies:
        W = np.linalg.inv(cov)
        info[g] = info.get(g, 0) + W
        vec[g] = vec.get(g, 0) + W @ xy
    if fallback is not None:
        for g, xy, cov in zip(fallback.labels.tolist(), fallback.xy, fallback.cov):
            if g not in info:
                info[g], vec[g] = np.linalg.inv(cov), np.linalg.solve(cov, xy)
    gids = sorted(info)
    covs = np.array([np.linalg.inv(info[g]) for g in gids]).reshape(-1, 2, 2)
    xy = np.array([covs[k] @ vec[g] for k, g in enumerate(gids)]).reshape(-1, 2)
    return LandmarkMap(np.array(gids, dtype=np.int64), xy, covs)


def _gated_assignment(points_a, covs_a, points_b, covs_b, gate: float) -> list[tuple[int, int]]:
    """One-to-one pairs ``(a, b)`` minimising the summed d² among pairs with d² ≤ ``gate``;
    ``d² = Δᵀ (Σ_a + Σ_b)⁻¹ Δ`` for independent ``a`` and ``b``."""
    delta = points_a[:, None, :] - points_b[None, :, :]
    S = covs_a[:, None] + covs_b[None, :]
    d2 = np.einsum("abi,abi->ab", delta, np.linalg.solve(S, delta[..., None])[..., 0])
    cost = np.where(d2 <= gate, d2, 1e12)
    rows, cols = linear_sum_assignment(cost)
    ok = cost[rows, cols] < 1e12
    return list(zip(rows[ok].tolist(), cols[ok].tolist()))
