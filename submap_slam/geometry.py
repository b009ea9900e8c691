"""SE(2) algebra on numpy arrays.

A pose is ``[x, y, θ]`` (metres, metres, radians); a trajectory is an ``(N, 3)`` array.
Points are ``(2,)`` or ``(N, 2)``. Every function accepts a single pose ``(3,)`` or a
stack ``(N, 3)`` and broadcasts like numpy. Angles are wrapped to ``[-π, π)``.

``compose(a, b)`` is ``a ⊕ b``: the pose ``b`` given in frame ``a`` expressed in the frame
in which ``a`` is given. ``between(a, b) = inverse(a) ⊕ b`` (gtsam's ``a.between(b)``).
:func:`align_se2` is the least-squares rigid motion between two point sets (map matching and
the trajectory metrics both use it).
"""

from __future__ import annotations

import math

import numpy as np

__all__ = [
    "wrap_angle",
    "point_transform_jacobians",
    "compose",
    "inverse",
    "between",
    "transform_points",
    "inverse_transform_points",
    "rotation",
    "compose_jacobians",
    "inverse_jacobian",
    "compose_jacobians_many",
    "inverse_jacobians_many",
    "align_se2",
]


_TWO_PI = 2.0 * math.pi


def wrap_angle(angle: np.ndarray | float) -> np.ndarray | float:
    """Wrap angles (radians) to ``[-π, π)``; keeps scalars scalar."""
    if isinstance(angle, (float, int)):  # fast path: filters wrap one heading per step
        wrapped = math.fmod(angle + math.pi, 2.0 * math.pi)
        wrapped = wrapped + 2.0 * math.pi if wrapped < 0.0 else wrapped
        wrapped -= math.pi
        return -math.pi if wrapped >= math.pi else wrapped
    wrapped = np.mod(np.add(angle, math.pi, dtype=float), _TWO_PI)  # a new array: changed in place below
    wrapped -= math.pi
    if wrapped.ndim == 0:
        return -math.pi if wrapped >= math.pi else float(wrapped)
    # np.mod of a rounding error below zero returns exactly 2π, which would give +π
    wrapped[wrapped >= math.pi] = -math.pi
    return wrapped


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


def compose_jacobians_many(a: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """:func:`compose_jacobians` row by row for poses ``a``, ``b`` ``(K, 3)``: two ``(K, 3, 3)``."""
    c, s = np.cos(a[:, 2]), np.sin(a[:, 2])
    J_a = np.zeros((len(a), 3, 3))
    J_a[:, 0, 0] = J_a[:, 1, 1] = J_a[:, 2, 2] = 1.0
    J_a[:, 0, 2], J_a[:, 1, 2] = -s * b[:, 0] - c * b[:, 1], c * b[:, 0] - s * b[:, 1]
    J_b = np.zeros((len(a), 3, 3))
    J_b[:, 0, 0], J_b[:, 0, 1], J_b[:, 1, 0], J_b[:, 1, 1], J_b[:, 2, 2] = c, -s, s, c, 1.0
    return J_a, J_b


def inverse_jacobians_many(a: np.ndarray) -> np.ndarray:
    """:func:`inverse_jacobian` row by row for poses ``a`` ``(K, 3)``: ``(K, 3, 3)``."""
    c, s = np.cos(a[:, 2]), np.sin(a[:, 2])
    J = np.zeros((len(a), 3, 3))
    J[:, 0, 0], J[:, 0, 1], J[:, 0, 2] = -c, -s, s * a[:, 0] - c * a[:, 1]
    J[:, 1, 0], J[:, 1, 1], J[:, 1, 2] = s, -c, c * a[:, 0] + s * a[:, 1]
    J[:, 2, 2] = -1.0
    return J


def align_se2(est_xy: np.ndarray, ref_xy: np.ndarray) -> np.ndarray:
    """Least-squares rigid alignment (no scale) of estimated points onto reference points.

    Kabsch/Umeyama in 2D: the rotation comes from the SVD of the ``2×2`` cross-covariance of the
    centred points, with the determinant-sign correction so that it is always a proper rotation
    (never a reflection), even when the best orthogonal fit would be one.

    Args:
        est_xy: ``(N, 2)`` estimated positions, metres, in the estimate's world frame.
        ref_xy: ``(N, 2)`` reference positions, metres, in the reference world frame; row ``k``
            corresponds to row ``k`` of ``est_xy``. Both must be finite.

    Returns:
        ``(3,)`` pose ``T = [tx, ty, θ]`` of the estimate's frame in the reference frame, minimising
        ``Σ‖transform_points(T, est_xy) − ref_xy‖²``. With all points coincident the rotation is
        undetermined (any θ fits equally well).

    Raises:
        ValueError: shapes differ or are not ``(N, 2)``, ``N < 2``, or non-finite values.
    """
    est = np.asarray(est_xy, dtype=float)
    ref = np.asarray(ref_xy, dtype=float)
    if est.ndim != 2 or est.shape[1] != 2 or est.shape != ref.shape:
        raise ValueError(
            f"est_xy and ref_xy must both have shape (N, 2), got {est.shape} and {ref.shape}"
        )
    if len(est) < 2:
        raise ValueError(f"SE(2) alignment needs at least 2 point pairs, got {len(est)}")
    if not (np.isfinite(est).all() and np.isfinite(ref).all()):
        raise ValueError("est_xy and ref_xy must be finite")
    est_mean, ref_mean = est.mean(axis=0), ref.mean(axis=0)
    cross_cov = (est - est_mean).T @ (ref - ref_mean)  # Σ e_k r_kᵀ
    u, _, vt = np.linalg.svd(cross_cov)
    reflection_fix = np.diag([1.0, np.sign(np.linalg.det(vt.T @ u.T))])
    rot = vt.T @ reflection_fix @ u.T
    translation = ref_mean - rot @ est_mean
    return np.array([translation[0], translation[1], np.arctan2(rot[1, 0], rot[0, 0])])


def point_transform_jacobians(theta: float, q: np.ndarray) -> np.ndarray:
    """``(N, 2, 3)`` Jacobians of ``T(q) = t + R(θ) q`` with respect to ``T = [x, y, θ]``."""
    c, s = math.cos(theta), math.sin(theta)
    J = np.zeros((len(q), 2, 3))
    J[:, 0, 0] = 1.0
    J[:, 1, 1] = 1.0
    J[:, 0, 2] = -s * q[:, 0] - c * q[:, 1]
    J[:, 1, 2] = c * q[:, 0] - s * q[:, 1]
    return J
