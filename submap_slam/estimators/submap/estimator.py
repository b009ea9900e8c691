"""``submap``: local EKF-SLAM submaps fused globally by a factor graph.

Each local submap is the plain EKF-SLAM filter run in its own base frame, closed by a
:class:`~submap_slam.estimators.submap.record.ClosingPolicy` (:mod:`.local`), so every local step costs O(1) in
the size of the whole map. A closed submap's landmarks get global ids (:mod:`.matching`:
known ids, or gated matching with the previous submap and CCDA/JCBB against older ones, with
PCM), and the submap is fused into the global graph by the configured strategy
(:mod:`~submap_slam.fusion.strategies`: ``joint`` submap joining over the bases and global
landmarks, or a ``pose_graph`` of the bases). After a kidnap (unknown association), the map
goes on as an unanchored piece until a closure found without a prior puts it in place
(:mod:`.relocalisation`). :meth:`SubmapEstimator.finalize` solves the whole graph, reads its
marginals and re-solves each submap's path given all the others.
"""

from __future__ import annotations

import time
import warnings
from collections import Counter
from typing import ClassVar

import numpy as np
from scipy.stats import chi2

from ...fusion.smoothing import SmoothedSubmap
from ...fusion.strategies import GlobalCovariances, make_fusion
from ...geometry import compose
from ...stream import Step
from ..base import Estimator, EstimatorSetup, LandmarkMap
from ..registry import register
from .config import SubmapConfig
from .duplicates import duplicate_pairs
from .local import LocalMap
from .matching import SubmapMatcher
from .record import Submap
from .relocalisation import LostDetector, UnanchoredPieces

__all__ = ["SubmapEstimator"]

MAX_MERGE_PASSES = 3
"""Global duplicate merges in ``finalize``: at most this many rounds of merging and solving
(each solve tightens the estimates, so a second round can find more)."""


@register
class SubmapEstimator(Estimator):
    """Local EKF-SLAM submaps fused by a global factor graph (see the module docstring).

    Attributes:
        submaps: the closed submaps, in order; each but the last released once fused
            (:meth:`~.record.Submap.released`: its factor holds the joint covariance).
        local: the open submap.
        matching: global landmark ids and the submap graph.
        fusion: the global graph.
        counts, timing: what happened (in :meth:`diagnostics`), and seconds spent matching,
            fusing (matching included) and finalising.
    """

    name = "submap"
    Config = SubmapConfig
    association_path: ClassVar[tuple[str, ...]] = ("local", "association")

    def __init__(self, setup: EstimatorSetup, config=None):
        super().__init__(setup, config)
        cfg = self.config
        self.known = cfg.local.association.mode == "known"
        self.counts: Counter = Counter()
        self.timing = {"matching": 0.0, "fusion": 0.0, "finalize": 0.0}
        self.batch_stats: dict[str, float] = {}
        self.fusion = make_fusion(cfg.fusion, setup.initial_pose, setup.initial_cov, cfg.solver,
                                  cfg.loop_closure.robust_kernel, cfg.loop_closure.kernel_threshold,
                                  cfg.relinearize_threshold, cfg.relinearize_skip)
        self.pieces = UnanchoredPieces()
        self.matching = SubmapMatcher(cfg, self.known, self.fusion, self.pieces, self.counts)
        self.local = LocalMap(setup, cfg, self.known, self.counts, self.fusion.warnings)
        watch = cfg.relocalisation.enabled and not self.known
        self._lost = LostDetector(cfg.relocalisation, setup.sensor) if watch else None
        self.submaps: list[Submap] = []
        self._recordings = []  # per closed submap, its steps and detections (local.Recording)
        self._covariances: GlobalCovariances | None = None
        self._smoothed: list[SmoothedSubmap] | None = None
        self._last_solve = 0  # submaps fused at the last global solve during the run

    @property
    def sees_landmark_ids(self) -> bool:
        return self.known

    # ----------------------------------------------------------------- steps
    def process(self, step: Step) -> np.ndarray:
        lost = self._lost
        if lost is not None:
            lost.before(self.local.filter)
        local_labels = self.local.process(step)
        kidnapped = lost is not None and lost.after(self.local.filter, local_labels, step.observations.z, self.local.steps - 1)
        labels = self.local.run_labels(local_labels)
        if kidnapped:
            # what the local map learnt since the streak of unmatched scans began is from the new place
            self.local.forget_since(lost.streak_step, lost.streak_labels)
            self.counts["kidnaps_detected"] += 1
            lost.reset()
            self._close(broken=True)
        elif self.local.should_close() and not (lost is not None and lost.suspicious):  # late while the CUSUM is above 0
            self._close(broken=False)
        return labels

    def _close(self, broken: bool) -> None:
        """Close the open submap (``broken``: it ends at a kidnap) and fuse it."""
        self.invalid_observations += self.local.filter.invalid_observations
        submap, recording = self.local.close(len(self.submaps), broken)
        self.submaps.append(submap)
        self._recordings.append(recording)
        t0 = time.perf_counter()
        self._fuse(submap, broken)
        self.timing["fusion"] += time.perf_counter() - t0

    def _fuse(self, submap: Submap, broken: bool) -> None:
        j = submap.index
        t0 = time.perf_counter()
        gids = self.matching.assign(submap, self.submaps)
        self.timing["matching"] += time.perf_counter() - t0
        if broken:
            self.pieces.break_after(j, self.matching.next_global)
        self.matching.add_sequential(submap)
        self.fusion.add_submap(submap.state, submap.cov, gids, submap.landmark_covs)
        if j > 0:  # its factor holds the previous submap's joint covariance; what matching reads stays
            self.submaps[j - 1] = self.submaps[j - 1].released()
        if self._solve_due(j + 1):
            if self.known and self.config.update_fraction > 0 and j + 1 > self.config.update_fraction_from:
                self.fusion.release_incremental()  # at growing gaps: Gauss–Newton steps, no iSAM2 tree kept
            self.fusion.update()
            self._last_solve = j + 1
            self.counts["global_solves"] += 1

    def _solve_due(self, closed: int) -> bool:
        """Whether the global graph is solved now, ``closed`` submaps fused: once the closures since
        the last solve reach ``update_every`` and, with known ids, ``update_fraction × (closed −
        update_fraction_from)`` (:class:`.config.SubmapConfig`)."""
        cfg = self.config
        gap = cfg.update_fraction * (closed - cfg.update_fraction_from) if self.known else 0.0
        return closed - self._last_solve >= max(cfg.update_every, gap)

    # ----------------------------------------------------------------- the end
    def finalize(self) -> None:
        if self.local.steps > 0:
            self._close(broken=False)
        t0 = time.perf_counter()
        self.batch_stats = self.fusion.solve(self.config.final_batch)
        if self.config.covariances:
            self._covariances = self.fusion.covariances()
            for _ in range(MAX_MERGE_PASSES if self.config.merge_duplicates and not self.known else 0):
                if self._covariances is None or not self._covariances.landmarks or not self._merge_duplicates():
                    break
                self.batch_stats = self.fusion.solve(self.config.final_batch)
                self._covariances = self.fusion.covariances()
            if self._covariances is None:
                warnings.warn(f"submap SLAM: {self.fusion.warnings[-1]}; base covariances are composed along the "
                              "submap graph instead, landmark covariances are not available", RuntimeWarning, stacklevel=2)
                start, start_cov = np.asarray(self.setup.initial_pose, float), np.asarray(self.setup.initial_cov, float)
                self._covariances = GlobalCovariances(self.matching.chain_base_covariances(start, start_cov), {})
            elif self.config.smooth_paths:
                self._smoothed = [self._smooth(s, joint) for s, joint in zip(self.submaps, self._covariances.joints)]
        self.timing["finalize"] = time.perf_counter() - t0

    def _merge_duplicates(self) -> int:
        """Merge the global landmarks the solved graph shows to be one object (:mod:`.duplicates`); how many pairs."""
        canonical, global_of = self.matching.canonical, self.matching.global_of
        holders: dict[int, set[int]] = {}
        for submap in self.submaps:
            for label in submap.labels.tolist():
                holders.setdefault(canonical(global_of[label]), set()).add(submap.index)
        gids, xy, covs = self.fusion.landmark_map(canonical, self._covariances, None)
        pairs = duplicate_pairs(gids, xy, covs, lambda a, b: bool(holders[a] & holders[b]),
                                self.fusion.landmark_difference_covariances,
                                float(chi2.ppf(self.config.duplicate_confidence, 2)))
        for a, b in pairs.tolist():
            self.matching.merge(max(a, b), min(a, b))
        self.counts["final_merges"] += len(pairs)
        return len(pairs)

    def _smooth(self, submap: Submap, joint_cov: np.ndarray) -> SmoothedSubmap:
        """The submap's path and landmarks re-solved given all other submaps (``joint_cov``: the
        joint marginal of its factor's variables); its filtered path composed with the base,
        with a warning, when that local problem is ill-posed."""
        j = submap.index
        recording = self._recordings[j]
        gid = {label: self.matching.global_of[label] for label in submap.labels.tolist()}  # as in its factor
        seen = [(t, z[keep], np.array([gid[lb] for lb in label[keep].tolist()], dtype=np.int64))
                for t, z, label in recording.detections
                if (keep := np.array([lb in gid for lb in label.tolist()], dtype=bool)).any()]
        base = self.fusion.base(j)
        start, _ = _compose_many(base, np.zeros((3, 3)), submap.poses, submap.pose_covs)
        try:
            return self.fusion.smooth(j, joint_cov, submap.first_pose, start, recording.steps, seen, self.setup.sensor)
        except RuntimeError as e:  # an ill-posed local problem (IndeterminantLinearSystem)
            self.fusion.warnings.append(f"submap {j}: path not smoothed, local problem ill-posed ({str(e).strip()[:80]})")
            self.counts["unsmoothed_submaps"] += 1
            poses, covs = _compose_many(base, self._base_cov_or_zero(j), submap.poses, submap.pose_covs)
            return SmoothedSubmap(poses, covs, np.zeros(0, np.int64), np.zeros((0, 2)), np.zeros((0, 2, 2)))

    # ----------------------------------------------------------------- results
    def _base_cov(self, i: int) -> np.ndarray:
        """``(3, 3)`` world covariance of base ``i`` (NaN before :meth:`finalize` or without covariances)."""
        return self._covariances.bases[i] if self._covariances is not None else np.full((3, 3), np.nan)

    def _base_cov_or_zero(self, i: int) -> np.ndarray:
        return self._covariances.base_or_zero(i) if self._covariances is not None else np.zeros((3, 3))

    def current_pose(self):
        i = len(self.submaps)
        pose, cov = self.local.filter.current_pose()
        world, covs = _compose_many(self.fusion.base(i), self._base_cov_or_zero(i), pose[None], cov[None])
        return world[0], covs[0]

    def trajectory(self):
        poses = [np.asarray(self.setup.initial_pose, dtype=float)[None]]
        covs = [np.asarray(self.setup.initial_cov, dtype=float)[None]]
        pieces = [(s.index, s.poses, s.pose_covs) for s in self.submaps]
        if self.local.steps > 0:
            local_poses, local_covs = self.local.filter.trajectory()
            pieces.append((len(self.submaps), local_poses, local_covs))
        for i, local_poses, local_covs in pieces:
            if self._smoothed is not None and i < len(self._smoothed):
                world, world_covs = self._smoothed[i].poses[1:], self._smoothed[i].pose_covs[1:]
            else:
                world, world_covs = _compose_many(self.fusion.base(i), self._base_cov(i), local_poses[1:], local_covs[1:])
            poses.append(world)
            covs.append(world_covs)
        return np.concatenate(poses), np.concatenate(covs)

    def landmark_map(self) -> LandmarkMap:
        """The global map of the fusion strategy (:meth:`~submap_slam.fusion.strategies.FusionStrategy.landmark_map`)."""
        return LandmarkMap(*self.fusion.landmark_map(self.matching.canonical, self._covariances, self._smoothed))

    def final_labels(self, labels: np.ndarray) -> np.ndarray:
        return self.matching.final_labels(labels)

    def diagnostics(self):
        d = super().diagnostics()
        d.update({k: int(v) for k, v in self.counts.items()})
        d["submaps"] = len(self.submaps)
        if self._lost is not None:  # the kidnap test's largest statistic and its threshold
            d["kidnap_statistic_max"], d["kidnap_threshold"] = self._lost.max_statistic, self._lost.threshold
        d["clique_sizes"] = np.array(self.matching.clique_sizes, dtype=np.int64)
        d.update({f"time_{k}": v for k, v in self.timing.items()})
        d["warnings"] = "; ".join(self.fusion.warnings)
        for key, value in self.batch_stats.items():
            d[f"batch_{key}"] = value
        chi2_value, d["dof"] = self.fusion.chi_square()  # of the global graph at its final estimate
        d["final_error"] = chi2_value / 2  # ½χ², as the batch solvers report it
        d["landmark_pairs"], d["landmark_pair_cross_covs"] = self.fusion.landmark_cross_covariances(
            self.matching.canonical, self._covariances)
        d["submap_bases"], _ = self.submap_frames()
        loops = self.matching.loop_edges()
        d["loop_edges"] = np.array([(u, v) for u, v, _ in loops], dtype=np.int64).reshape(-1, 2)
        d["loop_transforms"] = np.array([rel for _, _, rel in loops], dtype=float).reshape(-1, 3)
        d["submap_first_poses"] = np.array([s.first_pose for s in self.submaps], dtype=np.int64)
        proposals = self.matching.proposals()
        d["loop_proposals"] = len(proposals)
        d["loop_proposal_edges"] = np.array([(u, v) for u, v, _ in proposals], dtype=np.int64).reshape(-1, 2)
        d["loop_proposal_transforms"] = np.array([rel for _, _, rel in proposals], dtype=float).reshape(-1, 3)
        return d

    def submap_frames(self) -> tuple[np.ndarray, list[tuple[int, int, str]]]:
        """Optimised bases ``(n + 1, 3)`` in the world frame, and the submap graph's edges
        ``(i, j, "sequential" | "loop")`` — for plots of submap frames and loop closures."""
        bases = np.array([self.fusion.base(i) for i in range(len(self.submaps) + 1)])
        edges = [(u, v, data["kind"]) for u, v, data in self.matching.graph.edges(data=True)]
        return bases, edges


def _compose_many(base: np.ndarray, base_cov: np.ndarray, poses: np.ndarray, covs: np.ndarray):
    """``base ⊕ poses`` ``(k, 3)`` and covariances ``J_B Σ_B J_Bᵀ + J_p Σ_p J_pᵀ`` ``(k, 3, 3)``
    (base and poses independent); ``base`` ``(3,)`` world frame, ``poses`` in its frame."""
    world = compose(base, poses)
    c, s = np.cos(base[2]), np.sin(base[2])
    k = len(poses)
    J_B = np.tile(np.eye(3), (k, 1, 1))
    J_B[:, 0, 2] = -s * poses[:, 0] - c * poses[:, 1]
    J_B[:, 1, 2] = c * poses[:, 0] - s * poses[:, 1]
    J_p = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    world_covs = J_B @ base_cov @ np.swapaxes(J_B, 1, 2) + J_p @ covs @ J_p.T
    return world, world_covs
