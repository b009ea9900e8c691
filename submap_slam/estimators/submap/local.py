"""The open submap's life cycle: a local EKF in its own base frame, from opening to the closed :class:`Submap`.

Each submap is the plain EKF-SLAM filter (:class:`~submap_slam.estimators.EKFSlamEstimator`)
run from the origin of its base frame with zero covariance, so every local step costs O(1) in
the size of the whole map. :class:`LocalMap` feeds it the steps, keeps what the refinement and
the smoothing need (each step as a relative motion, the used detections), counts steps and
distance for the :class:`~submap_slam.estimators.submap.record.ClosingPolicy`, and closes it into a
:class:`~submap_slam.estimators.submap.record.Submap` — refined by a batch solve of its own data if configured,
with an unknown end pose if it ends at a kidnap — before opening the next one.

Labels: the local filter numbers its landmarks from 0; with unknown association a *run label*
is that plus an offset that grows by the labels each closed filter issued, so labels are unique
over the run. With known association, labels are the dataset's ids.
"""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass, replace

import numpy as np
from scipy.stats import chi2

from ...fusion.smoothing import refine_submap
from ...stream import Step
from ..base import EstimatorSetup
from ..ekf import EKFSlamEstimator
from .config import SubmapConfig
from .record import Submap
from .relocalisation import break_covariance

__all__ = ["LocalMap", "Recording"]


@dataclass(frozen=True)
class Recording:
    """A closed submap's own data, for the refinement and the smoothing (its base frame).

    Attributes:
        steps: ``k`` relative motions ``(δ (3,), Σ_tangent (3, 3))`` (``MotionModel.relative_motion``).
        detections: ``(local pose index, z (n, 2), run labels (n,))`` of the used detections
            (``z`` as the sensor gives it); after a refinement, only those of the submap's landmarks.
    """

    steps: list[tuple[np.ndarray, np.ndarray]]
    detections: list[tuple[int, np.ndarray, np.ndarray]]


class LocalMap:
    """The open submap and its local filter (see the module docstring).

    Args:
        setup: the estimator's setup (models; the local filter starts at the origin instead).
        config: the submap configuration (``local``, ``closing``, ``refine_submaps``, ``smooth_paths``).
        known: known association (labels are the dataset's ids).
        counts: where the closed filters' counters (``local_*``) and refinement failures are added.
        warnings: where refinement failures are recorded.
    """

    def __init__(self, setup: EstimatorSetup, config: SubmapConfig, known: bool, counts: Counter, warnings: list[str]):
        self.setup = setup
        self.config = config
        self.known = known
        self.counts = counts
        self.warnings = warnings
        self._label_offset = 0
        self._open(first_pose=0)

    def _open(self, first_pose: int) -> None:
        origin = EstimatorSetup(self.setup.motion, self.setup.sensor, np.zeros(3), np.zeros((3, 3)))
        self.filter = EKFSlamEstimator(origin, self.config.local)
        self.first_pose = first_pose
        """Index in the whole run of this submap's pose 0 (its base)."""
        self.steps = 0
        self.distance = 0.0
        """m travelled: the sum of the local estimate's step lengths."""
        self._steps: list[tuple[np.ndarray, np.ndarray]] = []
        self._detections: list[tuple[int, np.ndarray, np.ndarray]] = []

    def process(self, step: Step) -> np.ndarray:
        """Feed one step to the local filter; its local labels ``(k,)`` (-1: not used)."""
        before = self.filter.ekf.x[:2].copy()
        labels = self.filter.process(step)
        if self.config.records_paths:
            self._record(step, labels)
        self.steps += 1
        self.distance += float(np.hypot(*(self.filter.ekf.x[:2] - before)))
        return labels

    def run_labels(self, labels: np.ndarray) -> np.ndarray:
        """Local labels ``(k,)`` of this submap → run labels (-1 stays -1)."""
        return labels if self.known else np.where(labels >= 0, labels + self._label_offset, -1)

    def _record(self, step: Step, labels: np.ndarray) -> None:
        motion = self.setup.motion
        Q = step.control_cov if step.control_cov is not None else motion.noise_cov(step.control, step.dt)
        self._steps.append(motion.relative_motion(step.control, step.dt, Q))
        used = labels >= 0
        if used.any():
            obs = step.observations
            z = np.empty((np.count_nonzero(used), 2))
            z[:, 0], z[:, 1] = obs.range[used], obs.bearing[used]
            self._detections.append((len(self._steps), z, self.run_labels(labels[used])))

    def should_close(self) -> bool:
        """Whether the closing policy closes the submap now."""
        ekf = self.filter.ekf
        return self.config.closing.should_close(len(self.filter.confirmed_slots()), self.steps, self.distance,
                                                float(np.sqrt(ekf.P[2, 2])), self.setup.sensor.max_range)

    def forget_since(self, step: int, keep_labels: np.ndarray) -> None:
        """The robot was kidnapped during local step ``step``: drop the landmarks not among
        ``keep_labels`` (local labels, those known before), make that step's motion unknown
        (:func:`~.relocalisation.break_covariance`), and forget the detections after it — they
        matched an old landmark only by chance."""
        ekf = self.filter.ekf
        ekf.remove(np.flatnonzero(~np.isin(ekf.labels, keep_labels)))
        if step < len(self._steps):
            delta, _ = self._steps[step]
            self._steps[step] = (delta, break_covariance())
        self._detections = [d for d in self._detections if d[0] <= step]

    def close(self, index: int, broken: bool) -> tuple[Submap, Recording]:
        """Close the submap as number ``index`` of the chain and open the next one where it ended.

        ``broken``: it ends at a kidnap, so its end pose is unknown (the covariance's pose
        block is :func:`~.relocalisation.break_covariance`, uncorrelated with its landmarks).
        """
        local = self.filter
        local.drop_provisional()
        aliases = self._merge_duplicates()
        ekf = local.ekf
        labels = ekf.labels.copy() if self.known else ekf.labels + self._label_offset
        poses, covs = local.trajectory()
        submap = Submap(index, self.first_pose, ekf.x.copy(), ekf.P.copy(), labels, poses, covs)
        if self.config.refine_submaps:
            submap = self._refined(submap)
        if broken:
            cov = submap.cov.copy()
            cov[:3, :] = 0.0
            cov[:, :3] = 0.0
            cov[:3, :3] = break_covariance()
            submap = Submap(submap.index, submap.first_pose, submap.state, cov, submap.labels, submap.poses, submap.pose_covs)
        for key in ("matched", "new", "rejected", "pruned", "failed_updates"):
            self.counts[f"local_{key}"] += local.counts[key]
        if not self.known:
            self._label_offset += local.labels_issued
        recording = Recording(self._steps, self._detections)
        self._open(self.first_pose + self.steps)
        return replace(submap, aliases=aliases), recording

    def _merge_duplicates(self) -> dict[int, int]:
        """Merge the local landmarks that are one object; their aliases (run label → run label).

        Nearest-neighbour association starts a second landmark for an object whenever a
        detection misses the gate (a rate of 1 − confidence of the detections), and the next
        detections may then feed either copy. Two landmarks ``a``, ``b`` are merged
        (:meth:`~submap_slam.ekf.EKFSlam.merge`) when ``l_a − l_b`` is compatible with zero
        under their joint covariance (χ²₂ at ``merge_confidence``), neither
        is compatible so with a third, and no scan detected both (one scan does not see one
        object twice). Unknown association with recorded detections only.
        """
        ekf = self.filter.ekf
        n = ekf.num_landmarks
        if self.known or n < 2 or not self.config.records_paths:
            return {}
        offset = self._label_offset
        slot_of_run = {label + offset: slot for slot, label in enumerate(ekf.labels.tolist())}
        together = np.eye(n, dtype=bool)  # [a, b]: one scan detected both (a landmark and itself)
        for _, _, labels in self._detections:
            slots = [slot_of_run[lb] for lb in labels.tolist() if lb in slot_of_run]
            together[np.ix_(slots, slots)] = True
        idx = 3 + 2 * np.arange(n)[:, None] + np.arange(2)  # (n, 2) state indices
        block = ekf.P[idx[:, None, :, None], idx[None, :, None, :]]  # (n, n, 2, 2): P_ab
        own = block[np.arange(n), np.arange(n)]  # (n, 2, 2): P_aa
        S = own[:, None] + own[None, :] - block - np.swapaxes(block, 2, 3)  # cov of l_a − l_b
        S[np.arange(n), np.arange(n)] = np.eye(2)  # the diagonal is not a pair
        xy = ekf.landmarks()
        delta = xy[:, None] - xy[None, :]
        d2 = np.einsum("abi,abi->ab", delta, np.linalg.solve(S, delta[..., None])[..., 0])
        compatible = (d2 <= chi2.ppf(self.config.merge_confidence, 2)) & ~together
        local_labels = ekf.labels.copy()  # merging renumbers the slots
        aliases: dict[int, int] = {}
        for a, b in zip(*np.nonzero(np.triu(compatible))):
            if compatible[a].sum() != 1 or compatible[b].sum() != 1:
                continue  # ambiguous
            keep, drop = int(local_labels[a]), int(local_labels[b])
            ekf.merge(ekf.slot_of(keep), ekf.slot_of(drop))
            aliases[drop + offset] = keep + offset
        if aliases:
            self.counts["local_merged"] += len(aliases)
            self._detections = [(t, z, np.array([aliases.get(lb, lb) for lb in label.tolist()], dtype=np.int64))
                                for t, z, label in self._detections]
        return aliases

    def _refined(self, submap: Submap) -> Submap:
        """``submap`` with its state, covariance and path from the batch solve of its own data
        (unchanged, with a warning recorded, when that problem is ill-posed)."""
        known = set(submap.labels.tolist())
        detections = []
        for t, z, label in self._detections:
            keep = np.array([lb in known for lb in label.tolist()], dtype=bool)  # provisional ones were dropped
            if keep.any():
                detections.append((t, z[keep], label[keep]))
        self._detections = detections
        try:
            # with smoothing, the path's covariances are recomputed in finalize: keep the filter's until then
            refined = refine_submap(self._steps, detections, self.setup.sensor, submap.poses, submap.labels,
                                    submap.landmarks, pose_covariances=not self.config.smooth_paths)
        except RuntimeError as e:
            self.warnings.append(f"submap {submap.index}: not refined, local problem ill-posed ({str(e).strip()[:80]})")
            self.counts["unrefined_submaps"] += 1
            return submap
        pose_covs = submap.pose_covs if refined.pose_covs is None else refined.pose_covs
        return Submap(submap.index, submap.first_pose, refined.state, refined.cov, submap.labels, refined.poses, pose_covs)
