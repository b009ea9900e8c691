"""SE(2) algebra on numpy arrays.

A pose is ``[x, y, θ]`` (metres, metres, radians); a trajectory is an ``(N, 3)`` array.
Points are ``(2,)`` or ``(N, 2)``. Every function accepts a single pose ``(3,)`` or a
stack ``(N, 3)`` and broadcasts like numpy. Angles are wrapped to ``[-π, π)``.

``compose(a, b)`` is ``a ⊕ b``: the pose ``b`` given in frame ``a`` expressed in the frame
in which ``a`` is given. ``between(a, b) = inverse(a) ⊕ b`` (gtsam's ``a.between(b)``).
"""

from __future__ import annotations

import math

import numpy as np

__all__ = [
    "wrap_angle",
    "compose",
    "inverse",
    "between",
    "transform_points",
    "inverse_transform_points",
    "rotation",
    "compose_jacobians",
    "inverse_jacobian",
]


def wrap_angle(angle: np.ndarray | float) -> np.ndarray | float:
    """Wrap angles (radians) to ``[-π, π)``; keeps scalars scalar."""
    if isinstance(angle, (float, int)):  # fast path: filters wrap one heading per step
        wrapped = math.fmod(angle + math.pi, 2.0 * math.pi)
        wrapped = wrapped + 2.0 * math.pi if wrapped < 0.0 else wrapped
        wrapped -= math.pi
        return -math.pi if wrapped >= math.pi else wrapped
    wrapped = np.mod(np.asarray(angle, dtype=float) + np.pi, 2.0 * np.pi) - np.pi
    # np.mod of a rounding error below zero returns exactly 2π, which would give +π
    wrapped = np.where(wrapped >= np.pi, -np.pi, wrapped)
    return float(wrapped) if np.ndim(wrapped) == 0 else wrapped


def rotation(theta: float) -> np.ndarray:
    """The 2×2 rotation matrix of angle ``theta`` (radians)."""
    c, s = np.cos(theta), np.sin(theta)
    return np.array([[c, -s], [s, c]])


def compose(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``a ⊕ b`` for poses ``(3,)`` or ``(N, 3)`` (broadcast)."""
    a = np.asarray(a, dtype=float)
    b = np.asarray(b, dtype=float)
    c, s = np.cos(a[..., 2]), np.sin(a[..., 2])
    x = a[..., 0] + c * b[..., 0] - s * b[..., 1]
    y = a[..., 1] + s * b[..., 0] + c * b[..., 1]
    theta = wrap_angle(a[..., 2] + b[..., 2])
    return np.stack([x, y, np.broadcast_to(theta, np.shape(x))], axis=-1)


def inverse(a: np.ndarray) -> np.ndarray:
    """``⊖a``, the inverse pose, for ``(3,)`` or ``(N, 3)``."""
    a = np.asarray(a, dtype=float)
    c, s = np.cos(a[..., 2]), np.sin(a[..., 2])
    x = -c * a[..., 0] - s * a[..., 1]
    y = s * a[..., 0] - c * a[..., 1]
    return np.stack([x, y, np.broadcast_to(wrap_angle(-a[..., 2]), np.shape(x))], axis=-1)


def between(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``⊖a ⊕ b``: pose ``b`` expressed in the frame of ``a``."""
    return compose(inverse(a), b)


def transform_points(pose: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Map points given in the frame of ``pose`` (``(2,)`` or ``(N, 2)``) to the outer frame.

    ``pose`` is a single pose ``(3,)``, or ``(N, 3)`` paired row by row with ``(N, 2)`` points.
    """
    pose = np.asarray(pose, dtype=float)
    points = np.asarray(points, dtype=float)
    c, s = np.cos(pose[..., 2]), np.sin(pose[..., 2])
    x = pose[..., 0] + c * points[..., 0] - s * points[..., 1]
    y = pose[..., 1] + s * points[..., 0] + c * points[..., 1]
    return np.stack([x, y], axis=-1)


def inverse_transform_points(pose: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Express points given in the outer frame in the frame of ``pose``."""
    return transform_points(inverse(pose), points)


def compose_jacobians(a: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(∂(a ⊕ b)/∂a, ∂(a ⊕ b)/∂b)``, each ``(3, 3)``, for single poses in ``[x, y, θ]`` numbers.

    So ``cov(a ⊕ b) = J_a Σ_a J_aᵀ + J_b Σ_b J_bᵀ`` for independent ``a`` and ``b``.
    """
    c, s = math.cos(a[2]), math.sin(a[2])
    J_a = np.array([[1.0, 0.0, -s * b[0] - c * b[1]], [0.0, 1.0, c * b[0] - s * b[1]], [0.0, 0.0, 1.0]])
    J_b = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    return J_a, J_b


def inverse_jacobian(a: np.ndarray) -> np.ndarray:
    """``∂(⊖a)/∂a`` ``(3, 3)`` for a single pose in ``[x, y, θ]`` numbers."""
    c, s = math.cos(a[2]), math.sin(a[2])
    ux, uy = c * a[0] + s * a[1], -s * a[0] + c * a[1]  # Rᵀ t
    return np.array([[-c, -s, -uy], [s, -c, ux], [0.0, 0.0, -1.0]])
