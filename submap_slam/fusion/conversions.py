"""numpy ↔ gtsam conversions, noise models and variable keys."""

from __future__ import annotations

import gtsam
import numpy as np

__all__ = ["pose_key", "landmark_key", "base_key", "to_pose2", "from_pose2", "gaussian", "robust", "REGULARISATION"]

REGULARISATION = 1e-7
"""Added to the diagonal of covariances given to GTSAM: a step's covariance from (v, ω) is rank 2,
and a singular noise model makes Cholesky factorisation throw IndeterminantLinearSystem."""


def pose_key(k: int) -> int:
    """Key of robot pose ``k``."""
    return gtsam.symbol("x", k)


def landmark_key(label: int) -> int:
    """Key of the landmark with (non-negative) label ``label``."""
    return gtsam.symbol("l", label)


def base_key(i: int) -> int:
    """Key of the base frame of submap ``i``."""
    return gtsam.symbol("b", i)


def to_pose2(pose: np.ndarray) -> gtsam.Pose2:
    return gtsam.Pose2(float(pose[0]), float(pose[1]), float(pose[2]))


def from_pose2(pose: gtsam.Pose2) -> np.ndarray:
    return np.array([pose.x(), pose.y(), pose.theta()])


def gaussian(cov: np.ndarray) -> gtsam.noiseModel.Gaussian:
    """A Gaussian noise model of covariance ``cov``, regularised by :data:`REGULARISATION`."""
    cov = np.asarray(cov, dtype=float)
    return gtsam.noiseModel.Gaussian.Covariance(0.5 * (cov + cov.T) + REGULARISATION * np.eye(len(cov)))


def robust(noise: gtsam.noiseModel.Base, kernel: str | None, threshold: float) -> gtsam.noiseModel.Base:
    """Wrap ``noise`` in a robust kernel: ``None``, ``"huber"``, ``"cauchy"``, ``"dcs"``, ``"gm"``."""
    if kernel is None:
        return noise
    estimators = {
        "huber": gtsam.noiseModel.mEstimator.Huber,
        "cauchy": gtsam.noiseModel.mEstimator.Cauchy,
        "dcs": gtsam.noiseModel.mEstimator.DCS,
        "gm": gtsam.noiseModel.mEstimator.GemanMcClure,
    }
    if kernel not in estimators:
        raise ValueError(f"unknown robust kernel {kernel!r}; choose one of: {', '.join(estimators)}")
    return gtsam.noiseModel.Robust.Create(estimators[kernel].Create(threshold), noise)
