"""Local submaps: the record of a closed submap, and the policy that closes one.

A submap is an EKF-SLAM map built in its own base frame: the robot starts at the origin with
zero covariance, and the base's pose in the world is where the previous submap ended. Every
control and every detection is used in exactly one submap, so closed submaps are statistically
independent given their bases — the reason their information can be summed globally.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

__all__ = ["ClosingPolicy", "Submap"]


class ClosingPolicy(BaseModel):
    """When to close the current submap (after a step, whichever limit is reached first).

    The bounds keep every local step O(1) in the size of the whole map. ``None`` disables a limit;
    at least one must be set.

    Attributes:
        max_landmarks: landmarks in the local state (provisional ones included).
        max_steps: steps since the submap began.
        max_distance: metres travelled (sum of step lengths of the local estimate).
    """

    model_config = ConfigDict(extra="forbid")

    max_landmarks: int | None = Field(30, ge=1)
    max_steps: int | None = Field(None, ge=1)
    max_distance: float | None = Field(None, gt=0)

    def model_post_init(self, __context) -> None:
        if self.max_landmarks is None and self.max_steps is None and self.max_distance is None:
            raise ValueError("closing policy: set at least one of max_landmarks, max_steps, max_distance")

    def should_close(self, landmarks: int, steps: int, distance: float) -> bool:
        return (
            (self.max_landmarks is not None and landmarks >= self.max_landmarks)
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
        cov: ``(3 + 2m, 3 + 2m)`` its full joint covariance.
        labels: ``(m,)`` landmark labels, unique over the whole run (dataset ids in known mode).
        poses: ``(k + 1, 3)`` local trajectory from the base (pose 0 is the origin) to the end.
        pose_covs: ``(k + 1, 3, 3)`` filtered covariances of those poses.
    """

    index: int
    first_pose: int
    state: np.ndarray
    cov: np.ndarray
    labels: np.ndarray
    poses: np.ndarray
    pose_covs: np.ndarray

    @property
    def end_pose(self) -> np.ndarray:
        """``(3,)`` where the robot ended, i.e. the next submap's base in this frame."""
        return self.state[:3]

    @property
    def end_cov(self) -> np.ndarray:
        return self.cov[:3, :3]

    @property
    def landmarks(self) -> np.ndarray:
        """``(m, 2)`` landmark positions in the base frame."""
        return self.state[3:].reshape(-1, 2)

    @property
    def landmark_covs(self) -> np.ndarray:
        """``(m, 2, 2)`` marginal covariances of the landmarks."""
        idx = 3 + 2 * np.arange(len(self.labels))[:, None] + np.arange(2)
        return self.cov[idx[:, :, None], idx[:, None, :]]

    def landmark_block(self, rows: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Mean and joint covariance of ``[end pose; landmarks[rows]]`` (marginalising the rest)."""
        idx = np.concatenate([np.arange(3), (3 + 2 * np.asarray(rows)[:, None] + np.arange(2)).reshape(-1)])
        return self.state[idx], self.cov[np.ix_(idx, idx)]
