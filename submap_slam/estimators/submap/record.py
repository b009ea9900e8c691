"""Local submaps: the record of a closed submap, and the policy that closes one.

A submap is an EKF-SLAM map built in its own base frame: the robot starts at the origin with
zero covariance, and the base's pose in the world is where the previous submap ended. Every
control and every detection is used in exactly one submap, so closed submaps are statistically
independent given their bases — the reason their information can be summed globally.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

__all__ = ["ClosingPolicy", "Submap"]


class ClosingPolicy(BaseModel):
    """When to close the current submap: after a step, as soon as any bound that is set is reached.

    A closed submap enters the global graph as one Gaussian over its end pose and landmarks in
    its base frame (:func:`~submap_slam.fusion.factors.submap_factor`), linearised at the
    submap's own estimate. The defaults keep that Gaussian close to the submap's true likelihood
    and the local problem small, from the models alone (no dataset's rate or size):

    - ``max_heading_sigma`` = 3° bounds the linearisation error of rotations. A heading error
      ``δ`` of the robot in the base frame moves a point at lever arm ``ρ`` by
      ``ρ (sin δ, 1 − cos δ)`` (tangential, radial); the Gaussian keeps the first-order ``ρ δ``
      and drops ``ρ δ²/2``, a fraction ``δ/2`` of what it models: 2.6 % at ``δ = σ = 3°``,
      5.2 % at ``2σ``. The heading σ is the local EKF's (``P[2, 2]``), whose frame starts
      exact, so it measures the rotation uncertainty accumulated inside the submap.
    - ``max_distance_ranges`` = 1 bounds the lever arm ``ρ``: with at most one sensor range
      (the sensor model's ``max_range``) of travel, every landmark of the submap is within
      two ranges of every pose of it, so a heading error displaces the submap's map by no more
      than twice what it displaces a single scan's detections.
    - ``max_landmarks`` = 30 bounds the cost of a local EKF step (``O(n²)`` in its landmarks).
      It counts the *confirmed* landmarks: a provisional one (unknown association) is confirmed
      or pruned within ``provisional_scans`` scans, so the state holds at most that many scans'
      births more. Counting them closed submaps before anything could be confirmed where a scan
      sees many landmarks and clutter (random world 4, ~10 detections a scan: submaps of a
      median 2 steps, whose provisional landmarks were all dropped at closing, 55 % of the real
      detections).

    If one step's own heading noise exceeds ``max_heading_sigma``, every step closes a submap:
    the global graph is then the full problem (exact, and slow). Measurements of these defaults
    on the real datasets are in ``docs/methods.md``.

    ``None`` disables a bound; at least one must be set.

    Attributes:
        max_landmarks: confirmed landmarks in the local state.
        max_heading_sigma: rad, standard deviation of the robot heading in the submap's base frame.
        max_distance_ranges: distance travelled (sum of the local estimate's step lengths), in
            units of the sensor's ``max_range``.
        max_steps: steps since the submap began.
        max_distance: m travelled (sum of the local estimate's step lengths).
    """

    model_config = ConfigDict(extra="forbid")

    max_landmarks: int | None = Field(30, ge=1)
    max_heading_sigma: float | None = Field(math.radians(3.0), gt=0)
    max_distance_ranges: float | None = Field(1.0, gt=0)
    max_steps: int | None = Field(None, ge=1)
    max_distance: float | None = Field(None, gt=0)

    def model_post_init(self, __context) -> None:
        bounds = ("max_landmarks", "max_heading_sigma", "max_distance_ranges", "max_steps", "max_distance")
        if all(getattr(self, name) is None for name in bounds):
            raise ValueError(f"closing policy: set at least one of {', '.join(bounds)}")

    def should_close(self, landmarks: int, steps: int, distance: float, heading_sigma: float, sensor_range: float) -> bool:
        """Whether the open submap is to be closed now.

        Args:
            landmarks: confirmed landmarks in its local state.
            steps: steps since it began.
            distance: m travelled since it began.
            heading_sigma: rad, standard deviation of the robot heading in its base frame.
            sensor_range: m, the sensor model's ``max_range``.
        """
        return (
            (self.max_landmarks is not None and landmarks >= self.max_landmarks)
            or (self.max_heading_sigma is not None and heading_sigma >= self.max_heading_sigma)
            or (self.max_distance_ranges is not None and distance >= self.max_distance_ranges * sensor_range)
            or (self.max_steps is not None and steps >= self.max_steps)
            or (self.max_distance is not None and distance >= self.max_distance)
        )


@dataclass(frozen=True)
class Submap:
    """A closed submap, everything in its own base frame.

    Attributes:
        index: position in the chain (0-based).
        first_pose: index, in the whole run, of the submap's pose 0 (its base).
        state: ``(3 + 2m,)`` EKF mean ``[end pose; landmark 1; …; landmark m]``.
        cov: ``(3 + 2m, 3 + 2m)`` its full joint covariance; ``None`` once released
            (:meth:`released`: the fusion factor holds it, and later matching reads the marginals only).
        labels: ``(m,)`` landmark labels, unique over the whole run (dataset ids in known mode).
        poses: ``(k + 1, 3)`` local trajectory from the base (pose 0 is the origin) to the end.
        pose_covs: ``(k + 1, 3, 3)`` filtered covariances of those poses.
        aliases: run label → run label, landmarks of the local filter found to be one object
            when the submap was closed (the first merged into the second, not in ``labels``).
        marginals: ``(end_cov (3, 3), landmark_covs (m, 2, 2))`` held instead of ``cov`` once
            released; ``None`` while ``cov`` is held.
    """

    index: int
    first_pose: int
    state: np.ndarray
    cov: np.ndarray
    labels: np.ndarray
    poses: np.ndarray
    pose_covs: np.ndarray
    aliases: dict[int, int] = field(default_factory=dict)
    marginals: tuple[np.ndarray, np.ndarray] | None = None

    def released(self) -> Submap:
        """This submap without its joint covariance (``cov`` ``None``), :attr:`end_cov` and
        :attr:`landmark_covs` kept: a fused submap's joint covariance lives on in its fusion
        factor, and only the next submap's matching reads it (:meth:`landmark_block`)."""
        if self.cov is None:
            return self
        landmark_covs = self.landmark_covs
        landmark_covs.flags.writeable = False
        return replace(self, cov=None, marginals=(self.end_cov, landmark_covs))

    @property
    def end_pose(self) -> np.ndarray:
        """``(3,)`` where the robot ended, i.e. the next submap's base in this frame."""
        return self.state[:3]

    @property
    def end_cov(self) -> np.ndarray:
        """``(3, 3)`` covariance of the end pose (a copy: a view would keep the whole ``cov`` alive)."""
        return self.cov[:3, :3].copy() if self.cov is not None else self.marginals[0].copy()

    @property
    def landmarks(self) -> np.ndarray:
        """``(m, 2)`` landmark positions in the base frame."""
        return self.state[3:].reshape(-1, 2)

    @property
    def landmark_covs(self) -> np.ndarray:
        """``(m, 2, 2)`` marginal covariances of the landmarks."""
        if self.cov is None:
            return self.marginals[1]
        idx = 3 + 2 * np.arange(len(self.labels))[:, None] + np.arange(2)
        return self.cov[idx[:, :, None], idx[:, None, :]]

    def landmark_block(self, rows: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Mean and joint covariance of ``[end pose; landmarks[rows]]`` (marginalising the rest).

        Raises:
            ValueError: the joint covariance was released (:meth:`released`).
        """
        if self.cov is None:
            raise ValueError(f"submap {self.index}: its joint covariance was released")
        idx = np.concatenate([np.arange(3), (3 + 2 * np.asarray(rows)[:, None] + np.arange(2)).reshape(-1)])
        return self.state[idx], self.cov[np.ix_(idx, idx)]
