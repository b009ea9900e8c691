"""``dc``: Divide and Conquer SLAM (Paz, Tardós and Neira 2008): local EKF maps joined in a binary tree.

The run is cut into local maps, each the plain EKF-SLAM filter
(:class:`~submap_slam.estimators.ekf.EKFSlamEstimator`) started at the origin of its base frame
with zero covariance (the first one at the start pose, in the world frame), closed by the
submap estimator's :class:`~submap_slam.estimators.submap.record.ClosingPolicy`. A closed local
map is pushed on a stack as a map of level 0 and joined (:func:`~submap_slam.map_joining.join_maps`)
with its predecessor:

- ``schedule = "tree"``: while the two maps on top of the stack have the same level, they are
  joined into one of the next level (the binary tree of D&C: the map of level ``k`` covers
  ``2^k`` local maps). Each step costs O(1) in the local map, and the join of two maps of
  ``n/2`` features O(n²) once per ``2^k`` local maps, so the total cost is O(n²) and the
  amortised cost per step O(n) (the paper's claims), with spikes at the big joins.
- ``schedule = "sequential"``: every closed local map is joined into the one global map
  (sequential map joining): a join of O(n²) at every closing, O(n³) in total like the EKF.

Association at a join: the features of B (in B's frame, whose origin is A's robot) are paired
with A's by their dataset ids in known mode, otherwise by CCDA (default) or JCBB between A's features
expressed in A's robot frame (marginal covariances relative to the robot, where A is
certain) and B's; matched pairs are merged (B's label becomes an alias of A's).

The stack's maps are independent (disjoint data, each from a zero-covariance base), so the
robot's current global pose is the composition of their robot poses and the open local map's
(:meth:`DCEstimator.current_pose`); :meth:`DCEstimator.global_map` joins a copy of the stack
(the whole map with its full covariance; after every join in ``sequential`` mode it is the
stack's only map). ``finalize`` joins everything left; the landmark map is the final map's. With
``keep_bases`` (default) every join keeps B's base as a stored pose, so the final map holds the
base of every local map, and the trajectory is each local map's filtered path composed with its
base there; without, it is the filtered pose of every step (as the plain EKF's).
"""

from __future__ import annotations

import time
from typing import Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field
from scipy.spatial import cKDTree

from ..association.ccda import CCDAConfig, match_maps
from ..association.jcbb import JCBBMatchConfig, jcbb_match_maps
from ..ekf import ROBOT_DIM
from ..geometry import inverse_transform_points, rotation
from ..map_joining import StochasticMap, compose_pose, join_maps
from ..stream import Step
from .base import Estimator, EstimatorSetup, LandmarkMap
from .ekf import EKFConfig, EKFSlamEstimator
from .registry import register
from .submap.record import ClosingPolicy

__all__ = ["DCConfig", "DCEstimator", "relative_features", "match_features"]


class DCConfig(BaseModel):
    """Configuration of Divide and Conquer SLAM.

    Attributes:
        local: the local EKF of each local map (its ``association.mode`` is also the mode of the joins).
        closing: when a local map is closed (the submap estimator's policy and defaults: 30
            landmarks, 3° of heading σ, one sensor range of travel).
        schedule: ``tree`` (D&C) or ``sequential`` (each local map into the one global map).
        keep_bases: keep the base of every local map in the joined maps (3 state numbers per
            local map), so that ``finalize`` puts each local path on its base in the final map;
            otherwise the trajectory is the filtered pose of every step.
        matcher: association between two maps without ids: ``ccda`` (default: on the first 300 s
            of raw Victoria Park it leaves 133 landmarks, the plain EKF 129, JCBB 225) or ``jcbb``.
        jcbb: its settings.
        ccda: its settings.
    """

    model_config = ConfigDict(extra="forbid")

    local: EKFConfig = Field(default_factory=EKFConfig)
    closing: ClosingPolicy = Field(default_factory=ClosingPolicy)
    schedule: Literal["tree", "sequential"] = "tree"
    keep_bases: bool = True
    matcher: Literal["jcbb", "ccda"] = "ccda"
    jcbb: JCBBMatchConfig = Field(default_factory=JCBBMatchConfig)
    ccda: CCDAConfig = Field(default_factory=CCDAConfig)


def relative_features(m: StochasticMap) -> tuple[np.ndarray, np.ndarray]:
    """``m``'s features in its robot's frame: positions ``(n, 2)`` and marginal covariances
    ``(n, 2, 2)`` of ``p = R(θ)ᵀ (f − t)``, robot and cross blocks included (O(n))."""
    n = m.num_features
    if n == 0:
        return np.zeros((0, 2)), np.zeros((0, 2, 2))
    pose, f = m.pose, m.features()
    p = inverse_transform_points(pose, f)
    Rt = rotation(float(pose[2])).T
    d = f - pose[:2]
    J_r = np.empty((n, 2, 3))  # ∂p/∂(t, θ)
    J_r[:, :, :2] = -Rt
    J_r[:, 0, 2] = -np.sin(pose[2]) * d[:, 0] + np.cos(pose[2]) * d[:, 1]
    J_r[:, 1, 2] = -np.cos(pose[2]) * d[:, 0] - np.sin(pose[2]) * d[:, 1]
    idx = ROBOT_DIM + 2 * np.arange(n)[:, None] + np.arange(2)
    P_rr = m.P[:3, :3]
    P_rf = np.moveaxis(m.P[:3][:, idx], 1, 0)  # (n, 3, 2)
    P_ff = m.feature_covs()
    cross = J_r @ P_rf @ Rt.T
    cov = J_r @ P_rr @ np.swapaxes(J_r, 1, 2) + cross + np.swapaxes(cross, 1, 2) + Rt @ P_ff @ Rt.T
    return p, 0.5 * (cov + np.swapaxes(cov, 1, 2))


def match_features(a: StochasticMap, b: StochasticMap, config: DCConfig) -> np.ndarray:
    """Pair B's features with A's without labels, B's base being A's robot: ``config.matcher``
    (CCDA or JCBB) between A's features in A's robot frame (:func:`relative_features`) and B's,
    under the exact prior "B's frame is A's robot". Returns ``(m, 2)`` slots (in A, in B),
    empty when the matcher accepts no match."""
    if a.num_features == 0 or b.num_features == 0:
        return np.zeros((0, 2), dtype=np.int64)
    pa, ca = relative_features(a)
    pb, cb = b.features(), b.feature_covs()
    prior, prior_cov = np.zeros(3), 1e-9 * np.eye(3)
    if config.matcher == "jcbb":
        match, _ = jcbb_match_maps(pa, ca, pb, cb, config.jcbb, prior=prior, prior_cov=prior_cov)
    else:
        match, _ = match_maps(pa, ca, pb, cb, config.ccda, prior=prior, prior_cov=prior_cov)
    return np.zeros((0, 2), dtype=np.int64) if match is None else match.pairs


@register
class DCEstimator(Estimator):
    """Divide and Conquer SLAM (see the module docstring)."""

    name = "dc"
    Config = DCConfig
    association_path = ("local", "association")

    def __init__(self, setup: EstimatorSetup, config=None):
        super().__init__(setup, config)
        self.known = self.association_mode == "known"
        self._stack: list[tuple[StochasticMap, int, int]] = []  # (map, level, its first local map), oldest first
        self._paths: list[tuple[np.ndarray, np.ndarray]] = []  # per local map: its poses after pose 0, covariances
        self._prefix = (np.zeros(3), np.zeros((3, 3)))  # the stack's robot poses composed
        self._aliases: dict[int, int] = {}
        self._label_offset = 0
        self._poses = [np.array(setup.initial_pose, dtype=float)]
        self._covs = [np.array(setup.initial_cov, dtype=float)]
        self._nis: list[tuple[float, int]] = []
        self._joins: list[dict] = []
        self._local_maps = 0
        self._global: StochasticMap | None = None
        self._open(setup.initial_pose, setup.initial_cov)

    @property
    def sees_landmark_ids(self) -> bool:
        return self.known

    def _open(self, pose, cov) -> None:
        base = EstimatorSetup(self.setup.motion, self.setup.sensor, np.asarray(pose, dtype=float), np.asarray(cov, dtype=float))
        self.local = EKFSlamEstimator(base, self.config.local)
        self._steps = 0
        self._distance = 0.0

    # ------------------------------------------------------------------ steps
    def process(self, step: Step) -> np.ndarray:
        local = self.local
        before, invalid = local.ekf.x[:2].copy(), local.invalid_observations
        labels = local.process(step)
        self.invalid_observations += local.invalid_observations - invalid
        self._steps += 1
        self._distance += float(np.hypot(*(local.ekf.x[:2] - before)))
        labels = self._run_labels(labels)
        ekf = local.ekf
        if self.config.closing.should_close(ekf.num_landmarks, self._steps, self._distance,
                                            float(np.sqrt(ekf.P[2, 2])), self.setup.sensor.max_range):
            self._close()
        pose, cov = self.current_pose()
        self._poses.append(pose)
        self._covs.append(cov)
        return labels

    def _run_labels(self, labels: np.ndarray) -> np.ndarray:
        return labels if self.known else np.where(labels >= 0, labels + self._label_offset, -1)

    def _close(self) -> None:
        """Push the open local map on the stack, join as the schedule says, open the next one."""
        local = self.local
        local.drop_provisional()
        ekf = local.ekf
        self._nis.extend(local.nis)
        m = StochasticMap(ekf.x.copy(), ekf.P.copy(), self._run_labels(ekf.labels.copy()))
        if not self.known:
            self._label_offset += local.labels_issued
        poses, covs = local.trajectory()
        self._paths.append((poses[1:], covs[1:]))
        self._local_maps += 1
        self._push(m, self._local_maps - 1)
        self._open(np.zeros(3), np.zeros((3, 3)))

    def _push(self, m: StochasticMap, index: int) -> None:
        self._stack.append((m, 0, index))
        self._collapse(everything=self.config.schedule == "sequential")

    def _collapse(self, everything: bool) -> None:
        """Join the two maps on top of the stack while they have one level (or while there are
        two, if ``everything``); then recompute the composed pose of the stack."""
        while len(self._stack) >= 2 and (everything or self._stack[-1][1] == self._stack[-2][1]):
            (b, level_b, first_b), (a, level_a, first_a) = self._stack.pop(), self._stack.pop()
            self._stack.append((self._join(a, b, first_b), max(level_a, level_b) + 1, first_a))
        self._global = None
        self._prefix = (np.zeros(3), np.zeros((3, 3)))
        for s, _, _ in self._stack:
            self._prefix = compose_pose(*self._prefix, s.pose, s.pose_cov)

    def _join(self, a: StochasticMap, b: StochasticMap, first_b: int, record: bool = True) -> StochasticMap:
        """Join ``b`` (whose first local map is number ``first_b``) into ``a``."""
        t0 = time.perf_counter()
        pairs = self._pairs(a, b)
        joined, d2 = join_maps(a, b, pairs, first_b if self.config.keep_bases else None)
        if record:
            for ia, ib in pairs.tolist():
                if a.labels[ia] != b.labels[ib]:
                    self._aliases[int(b.labels[ib])] = int(a.labels[ia])
            if len(pairs):
                self._nis.append((d2, 2 * len(pairs)))
            self._joins.append({"features_a": a.num_features, "features_b": b.num_features, "pairs": len(pairs),
                                "d2": d2, "time": time.perf_counter() - t0})
        return joined

    def _pairs(self, a: StochasticMap, b: StochasticMap) -> np.ndarray:
        """``(m, 2)`` slots (in A, in B) of the features that are one object."""
        if self.known:
            _, ia, ib = np.intersect1d(a.labels, b.labels, return_indices=True)
            return np.column_stack([ia, ib]).astype(np.int64)
        return match_features(a, b, self.config)

    def current_pose(self) -> tuple[np.ndarray, np.ndarray]:
        """The robot's world pose: the stack's robot poses composed with the open local map's."""
        return compose_pose(*self._prefix, self.local.ekf.pose, self.local.ekf.pose_cov)

    def global_map(self) -> StochasticMap:
        """The whole map so far with its full covariance, robot at its last closing (the stack
        joined, newest first, on a copy; cached until the stack changes)."""
        if self._global is None:
            maps = [(m, first) for m, _, first in self._stack]
            if not maps:
                ekf = self.local.ekf
                return StochasticMap(ekf.x.copy(), ekf.P.copy(), self._run_labels(ekf.labels.copy()))
            while len(maps) > 1:
                (b, first_b), (a, first_a) = maps.pop(), maps.pop()
                maps.append((self._join(a, b, first_b, record=False), first_a))
            self._global = maps[0][0]
        return self._global

    def finalize(self) -> None:
        """Close the open local map (unless it is empty) and join everything on the stack."""
        if self._steps or not self._stack:
            self._close()
        self._collapse(everything=True)
        if self.config.keep_bases:
            self._place_paths()

    def _place_paths(self) -> None:
        """The trajectory from the final map: each local map's filtered path composed with its
        base there (the path taken as independent of the base: its covariance is the local one
        carried through the composition, plus the base's)."""
        final = self._stack[0][0]
        bases, base_covs = final.stored_poses()
        base_of = dict(zip(final.pose_labels.tolist(), zip(bases, base_covs)))
        poses, covs = [self._poses[0]], [self._covs[0]]
        for i, (path, path_covs) in enumerate(self._paths):
            if i == 0:  # the first local map is in the world frame
                poses.extend(path)
                covs.extend(path_covs)
                continue
            base, base_cov = base_of[i]
            for p, c in zip(path, path_covs):
                pose, cov = compose_pose(base, base_cov, p, c)
                poses.append(pose)
                covs.append(0.5 * (cov + cov.T))
        self._poses, self._covs = poses, covs

    # ------------------------------------------------------------------ results
    def final_labels(self, labels: np.ndarray) -> np.ndarray:
        out = np.asarray(labels, dtype=np.int64).copy()
        for i, label in enumerate(out.tolist()):
            while label in self._aliases:
                label = self._aliases[label]
            out[i] = label
        return out

    def trajectory(self):
        return np.array(self._poses), np.array(self._covs)

    def landmark_map(self) -> LandmarkMap:
        m = self.global_map()
        return LandmarkMap(m.labels.copy(), m.features().copy(), m.feature_covs())

    def diagnostics(self):
        d = super().diagnostics()
        d["local_maps"] = self._local_maps
        d["joins"] = len(self._joins)
        d["join_time"] = np.array([j["time"] for j in self._joins])
        d["join_pairs"] = np.array([j["pairs"] for j in self._joins], dtype=np.int64)
        d["join_chi2"] = np.array([j["d2"] for j in self._joins])  # χ² of each join's constraints, 2·pairs dof
        d["join_features"] = np.array([j["features_a"] + j["features_b"] for j in self._joins], dtype=np.int64)
        if self._nis:
            nis = np.array(self._nis)
            d["nis"], d["nis_dof"] = nis[:, 0], nis[:, 1].astype(int)
        d["landmark_pairs"], d["landmark_pair_cross_covs"] = _neighbour_cross_covariances(self.global_map())
        return d


def _neighbour_cross_covariances(m: StochasticMap, neighbours: int = 8) -> tuple[np.ndarray, np.ndarray]:
    """Label pairs ``(P, 2)`` of each feature with its ``neighbours`` nearest and their
    cross-covariances ``(P, 2, 2)`` m² (for :mod:`submap_slam.evaluation.health`'s map test;
    as :class:`~submap_slam.estimators.ekf.EKFSlamEstimator` reports them)."""
    n = m.num_features
    if n < 2:
        return np.zeros((0, 2), dtype=np.int64), np.zeros((0, 2, 2))
    xy = m.features()
    _, near = cKDTree(xy).query(xy, k=min(neighbours + 1, n))
    pairs = np.stack([np.repeat(np.arange(n), near.shape[1]), near.ravel()], axis=1)
    a, b = np.unique(np.sort(pairs[pairs[:, 0] != pairs[:, 1]], axis=1), axis=0).T
    rows = ROBOT_DIM + 2 * np.arange(n)[:, None] + np.arange(2)
    cross = m.P[rows[a][:, :, None], rows[b][:, None, :]]
    return np.stack([m.labels[a], m.labels[b]], axis=1), cross
