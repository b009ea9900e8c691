"""The estimator contract: what every method is given, what it must do, and its landmark map.

Every method (plain EKF, submap SLAM, reference solvers) implements :class:`Estimator`: it is
built from an :class:`EstimatorSetup` (models and start, never ground truth) and a validated
configuration, fed :class:`~submap_slam.stream.Step` objects one at a time, then finalised and
read: trajectory with covariances, landmark map with covariances, diagnostics.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np
from pydantic import BaseModel

from ..models import MotionModel, ObservationModel
from ..stream import Dataset, Step

__all__ = ["EstimatorSetup", "LandmarkMap", "Estimator"]


@dataclass(frozen=True)
class EstimatorSetup:
    """What an estimator may know before the first step: models and the start, no truth."""

    motion: MotionModel
    sensor: ObservationModel
    initial_pose: np.ndarray
    initial_cov: np.ndarray

    @classmethod
    def from_dataset(cls, dataset: Dataset) -> "EstimatorSetup":
        return cls(dataset.motion, dataset.sensor, dataset.initial_pose, dataset.initial_cov)


@dataclass(frozen=True)
class LandmarkMap:
    """Landmark estimates in the world frame.

    Attributes:
        labels: ``(M,)`` int, the estimator's landmark labels (dataset ids in known mode).
        xy: ``(M, 2)`` metres.
        cov: ``(M, 2, 2)`` marginal covariances, m².
    """

    labels: np.ndarray
    xy: np.ndarray
    cov: np.ndarray

    def __len__(self) -> int:
        return len(self.labels)


class Estimator(ABC):
    """One SLAM method. Subclasses set ``name`` and ``Config`` (a pydantic model)."""

    name: ClassVar[str]
    Config: ClassVar[type[BaseModel]]
    association_path: ClassVar[tuple[str, ...] | None] = None
    """Where the association mode lives in ``Config`` (e.g. ``("association",)``); ``None``: no choice."""
    calibrated_covariance: ClassVar[bool] = True
    """Whether the reported pose covariance is meant as the estimate's uncertainty. ``False`` for
    a particle filter, whose covariance is the spread of its particles: it collapses on long runs
    (Bailey et al. 2006), and the contract then checks the pose against an absolute bound only."""

    def __init__(self, setup: EstimatorSetup, config: BaseModel | dict | None = None):
        self.setup = setup
        self.config = self.Config.model_validate(config or {}) if not isinstance(config, self.Config) else config
        self.invalid_observations = 0

    @abstractmethod
    def process(self, step: Step) -> np.ndarray:
        """Consume one step; return the label given to each of its detections (``(k,)``, -1
        for a detection that was rejected or not used)."""

    @abstractmethod
    def current_pose(self) -> tuple[np.ndarray, np.ndarray]:
        """The latest pose ``(3,)`` and its covariance ``(3, 3)`` in the world frame."""

    @property
    def sees_landmark_ids(self) -> bool:
        """Whether the runner may show this estimator the dataset's landmark ids."""
        return False

    def finalize(self) -> None:
        """Called once after the last step (batch solves, final fusion). Default: nothing."""

    @property
    def association_mode(self) -> str | None:
        """The association mode in use, read from ``association_path``."""
        if self.association_path is None:
            return None
        node = self.config
        for name in self.association_path:
            node = getattr(node, name)
        return node.mode

    def final_labels(self, labels: np.ndarray) -> np.ndarray:
        """Map labels returned by :meth:`process` to the labels of :meth:`landmark_map` (after
        ``finalize``). Identity unless an estimator renames landmarks when it fuses them."""
        return labels

    @abstractmethod
    def trajectory(self) -> tuple[np.ndarray, np.ndarray]:
        """All ``K + 1`` poses ``(K + 1, 3)`` and their covariances ``(K + 1, 3, 3)``."""

    @abstractmethod
    def landmark_map(self) -> LandmarkMap:
        """The landmark map in the world frame."""

    def diagnostics(self) -> dict[str, Any]:
        """Counters and per-step series for reports; JSON-serialisable values or arrays."""
        return {"invalid_observations": self.invalid_observations}

    def _valid(self, step: Step) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Indices, measurements ``(k, 2)`` and ids of the usable detections of ``step``.

        Detections the sensor model calls invalid (non-finite; for range-bearing, a non-positive
        range) are rejected and counted. When all are valid the ids are the step's own array
        (read only).
        """
        obs = step.observations
        z = np.empty((len(obs.range), 2))
        z[:, 0], z[:, 1] = obs.range, obs.bearing
        ok = self.setup.sensor.is_valid(z)
        if ok.all():  # the usual case: no index arrays to build
            return np.arange(len(z)), z, obs.landmark_id
        self.invalid_observations += int(len(ok) - np.count_nonzero(ok))
        idx = np.flatnonzero(ok)
        return idx, z[idx], obs.landmark_id[idx]
