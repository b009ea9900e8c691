"""``ekf``: plain EKF-SLAM over the whole map (also the filter of every local submap)."""

from __future__ import annotations

import numpy as np
from pydantic import BaseModel, ConfigDict, Field
from scipy.spatial import cKDTree

from ..association import AssociationConfig, make_associator
from ..ekf import ROBOT_DIM, EKFSlam
from ..stream import Step
from .base import Estimator, LandmarkMap
from .registry import register

__all__ = ["EKFConfig", "EKFSlamEstimator"]


class EKFConfig(BaseModel):
    """Configuration of the plain EKF-SLAM baseline (also used by each local submap).

    Attributes:
        association: how detections are paired with landmarks.
        initial_capacity: landmark slots allocated up front (storage grows by doubling).
    """

    model_config = ConfigDict(extra="forbid")

    association: AssociationConfig = Field(default_factory=AssociationConfig)
    initial_capacity: int = Field(64, ge=1)


@register
class EKFSlamEstimator(Estimator):
    """Plain EKF-SLAM over the whole map in the world frame: O(n²) per step, O(n²) memory.

    Each step: predict with the control, associate the valid detections against the prior,
    one batched update with the matches, initialise new landmarks, prune stale provisional ones.
    The trajectory is the filtered (not smoothed) pose after each step.
    """

    name = "ekf"
    Config = EKFConfig
    association_path = ("association",)

    def __init__(self, setup, config=None):
        super().__init__(setup, config)
        self.ekf = EKFSlam(setup.initial_pose, setup.initial_cov, self.config.initial_capacity)
        self.associator = make_associator(self.config.association)
        self._poses = [np.array(setup.initial_pose, dtype=float)]
        self._covs = [np.array(setup.initial_cov, dtype=float)]
        self._next_label = 0
        self._scan = 0
        # indexed by label (labels the filter gives are dense counters): sightings, scan of birth
        self._sightings = np.zeros(self.config.initial_capacity, dtype=np.int64)
        self._born = np.zeros(self.config.initial_capacity, dtype=np.int64)
        self.counts = {"matched": 0, "new": 0, "rejected": 0, "pruned": 0, "failed_updates": 0}
        self.landmark_counts: list[int] = []
        self.nis: list[tuple[float, int]] = []

    @property
    def sees_landmark_ids(self) -> bool:
        return self.association_mode == "known"

    def process(self, step: Step) -> np.ndarray:
        setup = self.setup
        Q = step.control_cov if step.control_cov is not None else setup.motion.noise_cov(step.control, step.dt)
        self.ekf.predict(setup.motion, step.control, step.dt, Q)
        labels = np.full(len(step.observations), -1, dtype=np.int64)
        idx, z, ids = self._valid(step)
        if len(z):
            self._scan += 1
            self._observe(idx, z, ids, labels)
        self._poses.append(self.ekf.pose)
        self._covs.append(self.ekf.pose_cov)
        self.landmark_counts.append(self.ekf.num_landmarks)
        return labels

    def _observe(self, idx, z, ids, labels) -> None:
        ekf, sensor = self.ekf, self.setup.sensor
        a = self.associator.associate(ekf, sensor, z, ids)
        labels[idx[a.matched_obs]] = ekf.labels[a.matched_slots]
        try:
            nis = ekf.update(sensor, a.matched_slots, z[a.matched_obs], a.linearisation)
            self.nis.append((nis, 2 * len(a.matched_obs)))
        except np.linalg.LinAlgError:
            self.counts["failed_updates"] += 1
        new_labels = a.new_labels
        if len(new_labels):
            fresh = new_labels < 0  # the filter numbers these
            if fresh.any():
                new_labels = new_labels.copy()
                count = int(np.count_nonzero(fresh))
                new_labels[fresh] = np.arange(self._next_label, self._next_label + count)
                self._next_label += count
            ekf.augment(sensor, z[a.new_obs], new_labels)
            labels[idx[a.new_obs]] = new_labels
        self.counts["matched"] += len(a.matched_obs)
        self.counts["new"] += len(a.new_obs)
        self.counts["rejected"] += len(z) - len(a.matched_obs) - len(a.new_obs)
        if not self.associator.confirms_immediately:
            self._track_provisional(ekf.labels[a.matched_slots], new_labels)

    def _track_provisional(self, seen: np.ndarray, born: np.ndarray) -> None:
        """Count sightings per label and prune landmarks unconfirmed after the window."""
        if self._next_label > len(self._sightings):
            grow = max(self._next_label, 2 * len(self._sightings)) - len(self._sightings)
            self._sightings = np.concatenate([self._sightings, np.zeros(grow, dtype=np.int64)])
            self._born = np.concatenate([self._born, np.zeros(grow, dtype=np.int64)])
        np.add.at(self._sightings, seen, 1)
        self._sightings[born] = 1
        self._born[born] = self._scan
        labels = self.ekf.labels
        stale = np.flatnonzero(
            (self._sightings[labels] < self.config.association.confirm_after)
            & (self._scan - self._born[labels] >= self.config.association.provisional_scans)
        )
        if len(stale):
            self.ekf.remove(stale)
            self.counts["pruned"] += len(stale)

    def confirmed_slots(self) -> np.ndarray:
        """Slots of the landmarks that are confirmed (all of them in known-association mode)."""
        labels = self.ekf.labels
        if self.associator.confirms_immediately:
            return np.arange(len(labels))
        return np.flatnonzero(self._sightings[labels] >= self.config.association.confirm_after)

    def sightings(self, labels: np.ndarray) -> np.ndarray:
        """``(k,)`` how many scans saw each landmark of ``labels`` (tracked only while provisional
        landmarks are, i.e. not in known-association mode: zeros there)."""
        labels = np.asarray(labels, dtype=np.int64)
        inside = labels < len(self._sightings)
        out = np.zeros(len(labels), dtype=np.int64)
        out[inside] = self._sightings[labels[inside]]
        return out

    def drop_provisional(self) -> None:
        """Remove every unconfirmed landmark from the state (exact marginalisation)."""
        confirmed = np.zeros(self.ekf.num_landmarks, dtype=bool)
        confirmed[self.confirmed_slots()] = True
        self.ekf.remove(np.flatnonzero(~confirmed))

    @property
    def labels_issued(self) -> int:
        """How many labels the filter has given out (labels are ``0 … labels_issued − 1``)."""
        return self._next_label

    def current_pose(self):
        return self.ekf.pose, self.ekf.pose_cov

    def trajectory(self):
        return np.array(self._poses), np.array(self._covs)

    def landmark_map(self) -> LandmarkMap:
        slots = self.confirmed_slots()
        xy = self.ekf.landmarks()[slots] if len(slots) else np.zeros((0, 2))
        cov = self.ekf.landmark_covs(slots) if len(slots) else np.zeros((0, 2, 2))
        return LandmarkMap(self.ekf.labels[slots].copy(), xy, cov)

    def diagnostics(self):
        d = super().diagnostics()
        d.update(self.counts)
        d["landmark_count"] = np.array(self.landmark_counts)
        if self.nis:
            nis = np.array(self.nis)
            d["nis"], d["nis_dof"] = nis[:, 0], nis[:, 1].astype(int)
        d["landmark_pairs"], d["landmark_pair_cross_covs"] = self._neighbour_cross_covariances()
        return d

    def _neighbour_cross_covariances(self, neighbours: int = 8) -> tuple[np.ndarray, np.ndarray]:
        """Label pairs ``(P, 2)`` of each confirmed landmark with its ``neighbours`` nearest, and
        their cross-covariances ``(P, 2, 2)`` m² (for the map test of
        :mod:`submap_slam.evaluation.health`, which compares as many neighbours)."""
        slots = self.confirmed_slots()
        if len(slots) < 2:
            return np.zeros((0, 2), dtype=np.int64), np.zeros((0, 2, 2))
        xy = self.ekf.landmarks()[slots]
        _, near = cKDTree(xy).query(xy, k=min(neighbours + 1, len(slots)))
        pairs = np.stack([np.repeat(np.arange(len(slots)), near.shape[1]), near.ravel()], axis=1)
        a, b = np.unique(np.sort(pairs[pairs[:, 0] != pairs[:, 1]], axis=1), axis=0).T
        rows = ROBOT_DIM + 2 * slots[:, None] + np.arange(2)  # the state rows of each slot's landmark
        P = self.ekf.P
        cross = P[rows[a][:, :, None], rows[b][:, None, :]]
        labels = self.ekf.labels[slots]
        return np.stack([labels[a], labels[b]], axis=1), cross
