"""numpy ↔ gtsam conversions, noise models and variable keys."""

from __future__ import annotations

import math

import gtsam
import numpy as np
from scipy.linalg import solve_triangular

__all__ = ["pose_cov_body_to_world", "pose_cov_world_to_body", "pose_key", "landmark_key", "base_key", "key_index", "to_pose2", "from_pose2", "gaussian", "whitening", "robust", "REGULARISATION"]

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


def key_index(key: int) -> int:
    """The index (pose number, landmark label, submap number) of a key made by the functions above."""
    return int(gtsam.Symbol(key).index())


def to_pose2(pose: np.ndarray) -> gtsam.Pose2:
    return gtsam.Pose2(float(pose[0]), float(pose[1]), float(pose[2]))


def from_pose2(pose: gtsam.Pose2) -> np.ndarray:
    return np.array([pose.x(), pose.y(), pose.theta()])


def gaussian(cov: np.ndarray, regularisation: float = REGULARISATION) -> gtsam.noiseModel.Gaussian:
    """The Gaussian noise model of covariance ``cov`` ``(d, d)``, symmetrised, plus
    ``regularisation`` on its diagonal: the default :data:`REGULARISATION` for covariances that
    may be singular (a step's), ``0`` for exact ones (a sensor's ``R``, a prior).

    The model is GTSAM's smallest for the matrix: ``Diagonal`` (or ``Isotropic``) when the
    off-diagonal entries are zero, a full ``Gaussian`` otherwise.
    """
    cov = np.asarray(cov, dtype=float)
    return gtsam.noiseModel.Gaussian.Covariance(0.5 * (cov + cov.T) + regularisation * np.eye(len(cov)))


def whitening(cov: np.ndarray, regularisation: float = REGULARISATION) -> np.ndarray:
    """``(d, d)`` lower-triangular ``W = L⁻¹`` with ``L Lᵀ`` the covariance that :func:`gaussian`
    models (``cov`` symmetrised, plus ``regularisation`` on the diagonal): ``WᵀW = Σ⁻¹``, so
    ``|W e|²`` is the Mahalanobis norm of ``e`` (for factors that whiten their own error).

    Raises:
        numpy.linalg.LinAlgError: the regularised covariance is not positive definite.
    """
    cov = np.asarray(cov, dtype=float)
    L = np.linalg.cholesky(0.5 * (cov + cov.T) + regularisation * np.eye(len(cov)))
    return solve_triangular(L, np.eye(len(cov)), lower=True)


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


def _pose_jacobian(theta: float) -> np.ndarray:
    """``blockdiag(R(θ), 1)``: maps a body-frame tangent ``[vx, vy, ω]`` to a world ``[dx, dy, dθ]``."""
    c, s = math.cos(theta), math.sin(theta)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def pose_cov_body_to_world(theta: float, cov_body: np.ndarray) -> np.ndarray:
    """World-frame ``[x, y, θ]`` covariance of a pose from GTSAM's body-frame (tangent) one.

    GTSAM perturbs a ``Pose2`` on the right, ``x ⊕ ξ``, so to first order the world position moves
    by ``R(θ) ξ_xy`` and the heading by ``ξ_θ``: ``Σ_world = A Σ_body Aᵀ``, ``A = blockdiag(R(θ), 1)``.
    """
    A = _pose_jacobian(theta)
    return A @ np.asarray(cov_body, dtype=float) @ A.T


def pose_cov_world_to_body(theta: float, cov_world: np.ndarray) -> np.ndarray:
    """Inverse of :func:`pose_cov_body_to_world`: ``Σ_body = Aᵀ Σ_world A``."""
    A = _pose_jacobian(theta)
    return A.T @ np.asarray(cov_world, dtype=float) @ A
