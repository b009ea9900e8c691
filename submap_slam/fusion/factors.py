"""The factors between submaps: :func:`submap_factor`, one closed submap as one factor over its
bases and landmarks (``joint`` fusion); :func:`relative_pose_factor` between two bases
(``pose_graph`` fusion, loop closures); :func:`landmark_equality_factor` for a landmark found twice.

The submap factor: a submap ``i`` closed with EKF state ``z = [x_end; l_1; …; l_m]`` (its end
pose and landmarks in its own base frame) and covariance ``P`` becomes one factor over
``(B_i, B_{i+1}, L_1 … L_m)``:

    h = [between(B_i, B_{i+1}); R_iᵀ (L_1 − t_i); …; R_iᵀ (L_m − t_i)],   e = h ⊖ z,

with the heading difference wrapped and ``P`` as the noise covariance. Submaps built from
disjoint data are independent, so summing these factors counts no information twice.

Jacobians are with respect to GTSAM's local coordinates: a right perturbation
``B ⊕ Exp(ξ)`` of each pose (to first order ``t + R ξ_xy``, ``θ + ξ_θ``) and additive for a
point. With ``S = [[0, −1], [1, 0]]`` and ``d = R_iᵀ (t_{i+1} − t_i)``:

    ∂d/∂ξ_i = [−I, −S d],  ∂Δθ/∂ξ_i = [0, 0, −1],  ∂d/∂ξ_{i+1} = [R(θ_{i+1} − θ_i), 0],
    ∂l/∂ξ_i = [−I, −S l],  ∂l/∂L = R_iᵀ,

where ``l = R_iᵀ (L − t_i)`` and ``−S v = [v_y, −v_x]``.
"""

from __future__ import annotations

from collections.abc import Sequence

import gtsam
import numpy as np

from ..geometry import wrap_angle
from .conversions import gaussian, pose_cov_world_to_body, robust, to_pose2, whitening

__all__ = ["submap_factor", "submap_error", "relative_pose_factor", "landmark_equality_factor"]


def submap_error(
    base: np.ndarray, next_base: np.ndarray, landmarks_w: np.ndarray, z: np.ndarray, want_jacobians: bool = False
):
    """Error ``h ⊖ z`` of a submap factor (``(3 + 2m,)``) and, if asked, its Jacobians.

    Args:
        base, next_base: ``(3,)`` poses ``B_i``, ``B_{i+1}`` in the world frame.
        landmarks_w: ``(m, 2)`` global landmark positions, world frame.
        z: ``(3 + 2m,)`` the submap's estimate ``[x_end; l_1; …]`` in its base frame.

    Returns:
        ``error`` or ``(error, J_base (3+2m, 3), J_next (3+2m, 3), J_landmarks (m, 3+2m, 2))``.
    """
    if not want_jacobians:
        return _submap_error(base, next_base, landmarks_w, z, None)
    m = len(landmarks_w)
    J = np.zeros((3 + 2 * m, 6 + 2 * m))
    error = _submap_error(base, next_base, landmarks_w, z, J)
    J_landmarks = J[:, 6:].reshape(3 + 2 * m, m, 2).transpose(1, 0, 2)
    return error, J[:, :3], J[:, 3:6], J_landmarks


def _submap_error(base: np.ndarray, next_base: np.ndarray, landmarks_w: np.ndarray, z: np.ndarray,
                  J: np.ndarray | None) -> np.ndarray:
    """:func:`submap_error`, writing the Jacobian stacked in key order ``[B_i | B_{i+1} | L_1 | …]``
    (``(3 + 2m, 6 + 2m)``) into ``J`` (zeros on entry) when it is not ``None``."""
    c, s = np.cos(base[2]), np.sin(base[2])
    Rt = np.array([[c, s], [-s, c]])
    d = Rt @ (next_base[:2] - base[:2])
    local = (landmarks_w - base[:2]) @ Rt.T  # (m, 2)
    error = np.concatenate([d, [next_base[2] - base[2]], local.reshape(-1)]) - z
    error[2] = wrap_angle(error[2])
    if J is None:
        return error
    m = len(landmarks_w)
    J[0, 0] = J[1, 1] = -1.0
    J[:2, 2] = [d[1], -d[0]]
    J[2, 2] = -1.0
    J[3::2, 0] = -1.0
    J[4::2, 1] = -1.0
    J[3::2, 2] = local[:, 1]
    J[4::2, 2] = -local[:, 0]
    dtheta = next_base[2] - base[2]
    J[:2, 3:5] = [[np.cos(dtheta), -np.sin(dtheta)], [np.sin(dtheta), np.cos(dtheta)]]
    J[2, 5] = 1.0
    rows, cols = 3 + 2 * np.arange(m), 6 + 2 * np.arange(m)
    J[rows, cols], J[rows, cols + 1] = Rt[0, 0], Rt[0, 1]
    J[rows + 1, cols], J[rows + 1, cols + 1] = Rt[1, 0], Rt[1, 1]
    return error


def submap_factor(
    base_key: int, next_key: int, landmark_keys: Sequence[int], z: np.ndarray, cov: np.ndarray
) -> gtsam.CustomFactor:
    """The factor of one closed submap (see the module docstring); ``cov`` is its full EKF covariance.

    The factor is whitened in numpy: its error is ``W (h ⊖ z)`` with ``WᵀW = Σ⁻¹`` (:func:`~.conversions.whitening`
    of ``cov``, regularised as :func:`~.conversions.gaussian` does) under a unit noise model, so
    GTSAM's ``error`` is ``½ (h ⊖ z)ᵀ Σ⁻¹ (h ⊖ z)`` exactly as with ``gaussian(cov)``. One product
    ``W J`` replaces GTSAM's whitening of each key's block, and the blocks go back to GTSAM as
    column slices of one Fortran-ordered array, which pybind11 copies without reordering: a
    linearisation of a 30-landmark submap took about a third of the time of the Gaussian-model factor.
    """
    z = np.asarray(z, dtype=float).copy()
    W = whitening(cov)
    m = len(landmark_keys)
    columns = [(0, 3), (3, 6), *((6 + 2 * j, 8 + 2 * j) for j in range(m))]

    def error(this: gtsam.CustomFactor, values: gtsam.Values, jacobians) -> np.ndarray:
        keys = this.keys()
        b0, b1 = values.atPose2(keys[0]), values.atPose2(keys[1])
        base = np.array([b0.x(), b0.y(), b0.theta()])
        next_base = np.array([b1.x(), b1.y(), b1.theta()])
        landmarks = np.array([values.atPoint2(k) for k in keys[2:]]).reshape(m, 2)
        if jacobians is None:
            return W @ _submap_error(base, next_base, landmarks, z, None)
        J = np.zeros((3 + 2 * m, 6 + 2 * m))
        e = _submap_error(base, next_base, landmarks, z, J)
        WJ = (J.T @ W.T).T  # W J, Fortran-ordered: each key's columns are contiguous
        for n, (a, b) in enumerate(columns):
            jacobians[n] = WJ[:, a:b]
        return W @ e

    return gtsam.CustomFactor(gtsam.noiseModel.Unit.Create(len(z)), [base_key, next_key, *landmark_keys], error)


def relative_pose_factor(
    key_from: int, key_to: int, transform: np.ndarray, cov_world: np.ndarray,
    kernel: str | None = None, threshold: float = 1.345,
) -> gtsam.BetweenFactorPose2:
    """``between(B_from, B_to) = transform`` ``(3,)``, with the covariance ``cov_world`` ``(3, 3)``
    of ``transform`` in ``key_from``'s frame (``x, y, θ``), converted to GTSAM's tangent and
    regularised; wrapped in a robust ``kernel`` of width ``threshold`` σ (see
    :func:`~.conversions.robust`) when one is named."""
    transform = np.asarray(transform, dtype=float)
    noise = robust(gaussian(pose_cov_world_to_body(transform[2], cov_world)), kernel, threshold)
    return gtsam.BetweenFactorPose2(key_from, key_to, to_pose2(transform), noise)


def landmark_equality_factor(key_a: int, key_b: int, sigma: float) -> gtsam.BetweenFactorPoint2:
    """``L_b − L_a = 0`` with isotropic standard deviation ``sigma`` [m]: two landmark variables
    found to be one object."""
    return gtsam.BetweenFactorPoint2(key_a, key_b, np.zeros(2), gtsam.noiseModel.Isotropic.Sigma(2, sigma))
