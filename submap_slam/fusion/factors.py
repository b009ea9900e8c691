"""The submap-joining factor: one closed submap as one factor over its bases and landmarks.

A submap ``i`` closed with EKF state ``z = [x_end; l_1; …; l_m]`` (its end pose and landmarks in
its own base frame) and covariance ``P`` becomes one factor over ``(B_i, B_{i+1}, L_1 … L_m)``:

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
from .conversions import gaussian

__all__ = ["submap_factor", "submap_error"]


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
    c, s = np.cos(base[2]), np.sin(base[2])
    Rt = np.array([[c, s], [-s, c]])
    d = Rt @ (next_base[:2] - base[:2])
    local = (landmarks_w - base[:2]) @ Rt.T  # (m, 2)
    h = np.concatenate([d, [next_base[2] - base[2]], local.reshape(-1)])
    error = h - z
    error[2] = wrap_angle(error[2])
    if not want_jacobians:
        return error
    m = len(landmarks_w)
    J_base = np.zeros((3 + 2 * m, 3))
    J_base[:2, :2] = -np.eye(2)
    J_base[:2, 2] = [d[1], -d[0]]
    J_base[2, 2] = -1.0
    J_base[3::2, 0] = -1.0
    J_base[4::2, 1] = -1.0
    J_base[3::2, 2] = local[:, 1]
    J_base[4::2, 2] = -local[:, 0]
    J_next = np.zeros((3 + 2 * m, 3))
    dtheta = next_base[2] - base[2]
    J_next[:2, :2] = [[np.cos(dtheta), -np.sin(dtheta)], [np.sin(dtheta), np.cos(dtheta)]]
    J_next[2, 2] = 1.0
    J_landmarks = np.zeros((m, 3 + 2 * m, 2))
    rows = 3 + 2 * np.arange(m)
    J_landmarks[np.arange(m), rows] = Rt[0]
    J_landmarks[np.arange(m), rows + 1] = Rt[1]
    return error, J_base, J_next, J_landmarks


def submap_factor(
    base_key: int, next_key: int, landmark_keys: Sequence[int], z: np.ndarray, cov: np.ndarray
) -> gtsam.CustomFactor:
    """The factor of one closed submap (see the module docstring); ``cov`` is its full EKF covariance."""
    z = np.asarray(z, dtype=float).copy()
    m = len(landmark_keys)

    def error(this: gtsam.CustomFactor, values: gtsam.Values, jacobians) -> np.ndarray:
        keys = this.keys()
        b0, b1 = values.atPose2(keys[0]), values.atPose2(keys[1])
        base = np.array([b0.x(), b0.y(), b0.theta()])
        next_base = np.array([b1.x(), b1.y(), b1.theta()])
        landmarks = np.array([values.atPoint2(k) for k in keys[2:]]).reshape(m, 2)
        if jacobians is None:
            return submap_error(base, next_base, landmarks, z)
        e, J_base, J_next, J_landmarks = submap_error(base, next_base, landmarks, z, want_jacobians=True)
        jacobians[0] = J_base
        jacobians[1] = J_next
        for j in range(m):
            jacobians[2 + j] = J_landmarks[j]
        return e

    return gtsam.CustomFactor(gaussian(cov), [base_key, next_key, *landmark_keys], error)
