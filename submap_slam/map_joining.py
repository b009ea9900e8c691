"""EKF map joining (Tardós et al. 2002; Paz, Tardós and Neira 2008): two stochastic maps into one.

A *stochastic map* is an EKF-SLAM state ``x = [robot pose (3); feature 0 (2); …]`` with its full
covariance ``P``, in one base frame (:class:`StochasticMap`; the same layout as
:class:`~submap_slam.ekf.EKFSlam`). Map B is built after map A, from its own data, starting
at the origin of its base frame with zero covariance, and B's base is A's robot at the moment B
started. The two are then statistically independent, and :func:`join_maps`:

1. carries B's robot and features into A's frame, ``r_AB = r_A ⊕ r_B``, ``f = T(r_A) q`` with
   ``T(r_A) q = t_A + R(θ_A) q`` (:func:`transform_map`), and stacks
   ``x = [r_AB; f_A; f_B in A]`` with the covariance ``J diag(P_A, P_B) Jᵀ`` of that composition
   (:func:`transform_map_jacobians`); the cross-covariance between A's features and B's comes
   through ``r_A``;
2. makes one EKF update with the exact linear constraint ``h = (B's feature in A) − (A's
   feature) = 0`` for every matched pair (``χ²`` statistic returned), after which each pair is
   one number twice, and deletes B's copy.

A map may also carry *stored poses* after its features (``[robot; features; stored poses]``):
joining can keep A's robot, B's base, as one (``base_label``), so that a map joined from many
local maps holds the base of each and their paths can be put back in the final frame. Stored
poses are carried into A's frame like the robot.

Cost, for a joined map of ``N`` state numbers and ``m`` matched pairs: O(N²) to stack, O(m N²)
for the update. Linear-Gaussian maps (e.g. a heading known exactly) join exactly to what one
Kalman filter over the concatenated data gives; otherwise the composition is linearised once,
at the two maps' estimates (``tests/test_map_joining.py`` measures both).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.linalg import solve_triangular

from .ekf import ROBOT_DIM
from .geometry import compose, compose_jacobians, point_transform_jacobians, rotation, transform_points, wrap_angle

__all__ = ["StochasticMap", "transform_map", "transform_map_jacobians", "join_maps", "compose_pose"]

_UPDATE_BLOCK = 256  # rows of P per block of the covariance update (as in ekf.py)


@dataclass(frozen=True)
class StochasticMap:
    """A robot pose, point features and stored poses with their full joint covariance, in one base frame.

    Attributes:
        x: ``(3 + 2n + 3k,)`` mean ``[robot x, y, θ; f0x, f0y, …; stored pose 0 x, y, θ; …]``,
            metres and radians.
        P: its ``(3 + 2n + 3k)²`` covariance.
        labels: ``(n,)`` int, one label per feature (unique within the map).
        pose_labels: ``(k,)`` int, one label per stored pose (e.g. the local map it is the base of).
    """

    x: np.ndarray
    P: np.ndarray
    labels: np.ndarray
    pose_labels: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))

    def __post_init__(self) -> None:
        d = ROBOT_DIM + 2 * len(self.labels) + 3 * len(self.pose_labels)
        if self.x.shape != (d,) or self.P.shape != (d, d):
            raise ValueError(f"stochastic map: {len(self.labels)} labels and {len(self.pose_labels)} pose labels need "
                             f"x of shape ({d},) and P of shape ({d}, {d}), got {self.x.shape} and {self.P.shape}")

    @property
    def num_features(self) -> int:
        return len(self.labels)

    @property
    def num_poses(self) -> int:
        return len(self.pose_labels)

    @property
    def pose(self) -> np.ndarray:
        """``(3,)`` robot pose in the base frame."""
        return self.x[:3]

    @property
    def pose_cov(self) -> np.ndarray:
        return self.P[:3, :3]

    def features(self) -> np.ndarray:
        """``(n, 2)`` feature positions in the base frame."""
        return self.x[ROBOT_DIM : ROBOT_DIM + 2 * self.num_features].reshape(-1, 2)

    def feature_covs(self) -> np.ndarray:
        """``(n, 2, 2)`` marginal covariances of the features."""
        idx = ROBOT_DIM + 2 * np.arange(self.num_features)[:, None] + np.arange(2)
        return self.P[idx[:, :, None], idx[:, None, :]]

    def stored_poses(self) -> tuple[np.ndarray, np.ndarray]:
        """``(k, 3)`` stored poses in the base frame and their ``(k, 3, 3)`` marginal covariances."""
        idx = ROBOT_DIM + 2 * self.num_features + 3 * np.arange(self.num_poses)[:, None] + np.arange(3)
        return self.x[idx], self.P[idx[:, :, None], idx[:, None, :]]


def _layout(n: int, k: int) -> tuple[slice, slice]:
    """Slices of the features and of the stored poses in a state of ``n`` features and ``k`` poses."""
    f_end = ROBOT_DIM + 2 * n
    return slice(ROBOT_DIM, f_end), slice(f_end, f_end + 3 * k)


def transform_map(base: np.ndarray, x_b: np.ndarray, n: int | None = None) -> np.ndarray:
    """Map B's state ``x_b`` (in B's frame; ``n`` features, default all the rest, then stored
    poses) expressed in A's frame, ``base (3,)`` being B's origin in A's frame:
    ``[base ⊕ r_B; T(base) q_0; …; base ⊕ p_0; …]``."""
    x_b = np.asarray(x_b, dtype=float)
    n = (len(x_b) - ROBOT_DIM) // 2 if n is None else n
    fs, ps = _layout(n, (len(x_b) - ROBOT_DIM - 2 * n) // 3)
    out = np.empty_like(x_b)
    out[:3] = compose(base, x_b[:3])
    out[fs] = transform_points(base, x_b[fs].reshape(-1, 2)).reshape(-1)
    out[ps] = compose(base, x_b[ps].reshape(-1, 3)).reshape(-1)
    return out


def transform_map_jacobians(base: np.ndarray, x_b: np.ndarray, n: int | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Jacobians of :func:`transform_map` at ``(base, x_b)``.

    Returns:
        ``J_base (len(x_b), 3)``, the derivative with respect to ``base``; and ``rot (2, 2)``, the
        rotation ``R(θ_base)``: the derivative with respect to ``x_b`` is block diagonal,
        ``diag(R, 1)`` for the robot and each stored pose and ``R`` for each feature.
    """
    x_b = np.asarray(x_b, dtype=float)
    n = (len(x_b) - ROBOT_DIM) // 2 if n is None else n
    fs, ps = _layout(n, (len(x_b) - ROBOT_DIM - 2 * n) // 3)
    J_base = np.empty((len(x_b), 3))
    J_base[:3] = compose_jacobians(base, x_b[:3])[0]
    J_base[fs] = point_transform_jacobians(float(base[2]), x_b[fs].reshape(-1, 2)).reshape(-1, 3)
    poses = x_b[ps].reshape(-1, 3)
    c, s = np.cos(base[2]), np.sin(base[2])
    J_p = np.zeros((len(poses), 3, 3))
    J_p[:, 0, 0] = J_p[:, 1, 1] = J_p[:, 2, 2] = 1.0
    J_p[:, 0, 2] = -s * poses[:, 0] - c * poses[:, 1]
    J_p[:, 1, 2] = c * poses[:, 0] - s * poses[:, 1]
    J_base[ps] = J_p.reshape(-1, 3)
    return J_base, rotation(float(base[2]))


def _rotate_rows(M: np.ndarray, rot: np.ndarray, n: int) -> np.ndarray:
    """``diag(R, 1, R, …, R, R, 1, …) M`` for ``M`` with the rows of a state of ``n`` features
    (then stored poses): R on every xy pair, 1 on every heading; O(rows · columns)."""
    fs, ps = _layout(n, (len(M) - ROBOT_DIM - 2 * n) // 3)
    k = M.shape[1]
    out = np.empty_like(M)
    out[:2] = rot @ M[:2]
    out[2] = M[2]
    out[fs] = np.einsum("ij,ajk->aik", rot, M[fs].reshape(-1, 2, k)).reshape(-1, k)
    poses = M[ps].reshape(-1, 3, k)
    rotated = np.empty_like(poses)
    rotated[:, :2] = np.einsum("ij,ajk->aik", rot, poses[:, :2])
    rotated[:, 2] = poses[:, 2]
    out[ps] = rotated.reshape(-1, k)
    return out


def compose_pose(a: np.ndarray, cov_a: np.ndarray, b: np.ndarray, cov_b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``a ⊕ b`` of independent poses ``(3,)`` with covariances ``(3, 3)``, and its covariance."""
    J_a, J_b = compose_jacobians(a, b)
    return compose(a, b), J_a @ cov_a @ J_a.T + J_b @ cov_b @ J_b.T


def join_maps(a: StochasticMap, b: StochasticMap, pairs: np.ndarray | list,
              base_label: int | None = None) -> tuple[StochasticMap, float]:
    """Join map B (base = A's robot) into map A (see the module docstring).

    Args:
        a: map A, in its base frame.
        b: map B, in B's base frame, built independently of A from zero base covariance.
        pairs: ``(m, 2)`` int, rows ``(feature slot in A, feature slot in B)`` of the features
            that are one object; each slot at most once.
        base_label: if given, A's robot (B's base) is kept in the joined map as a stored pose
            with this label (otherwise it is marginalised out).

    Returns:
        The joined map in A's frame, ``[r_A ⊕ r_B; A's features (A's labels); B's unmatched
        features in B's order (B's labels); A's stored poses; B's base (if kept); B's stored
        poses]``, and the statistic ``νᵀ S⁻¹ ν`` of the matched constraints (χ² with ``2m`` dof
        when the pairing is right; 0 with no pairs).

    Raises:
        ValueError: a pair names a slot outside its map or a slot twice, or a B label that is
            not matched is also one of A's labels.
        numpy.linalg.LinAlgError: the constraints' covariance is singular.
    """
    pairs = np.asarray(pairs, dtype=np.int64).reshape(-1, 2)
    na, nb = a.num_features, b.num_features
    if len(pairs) and (pairs[:, 0].min() < 0 or pairs[:, 0].max() >= na or pairs[:, 1].min() < 0 or pairs[:, 1].max() >= nb):
        raise ValueError(f"join_maps: pairs must name slots in 0..{na - 1} of A and 0..{nb - 1} of B")
    if len(np.unique(pairs[:, 0])) != len(pairs) or len(np.unique(pairs[:, 1])) != len(pairs):
        raise ValueError("join_maps: a feature slot appears in two pairs")
    unmatched = np.ones(nb, dtype=bool)
    unmatched[pairs[:, 1]] = False
    clash = np.intersect1d(a.labels, b.labels[unmatched])
    if len(clash):
        raise ValueError(f"join_maps: labels {clash[:5].tolist()} are in both maps but not paired")

    # Stacked order: [r_AB; A's features and stored poses; B's base (kept); B's features and stored poses].
    keep_base = base_label is not None
    da, db = len(a.x), len(b.x)
    i_end = da + (3 if keep_base else 0)  # rows [3, i_end) are copies of A's numbers
    N = i_end + db - 3
    g = np.concatenate([np.arange(3), np.arange(i_end, N)])  # rows from B (through A's robot)
    copied = np.concatenate([np.arange(3, da), np.arange(3 if keep_base else 0)])  # A's indices of rows 3..i_end
    J_base, rot = transform_map_jacobians(a.pose, b.x, nb)

    x = np.empty(N)
    xb = transform_map(a.pose, b.x, nb)
    x[:3], x[3:i_end], x[i_end:] = xb[:3], a.x[copied], xb[3:]

    # J diag(P_A, P_B) Jᵀ: A's block through J_base on its robot, B's rotated into A's frame.
    P = np.empty((N, N))
    P[3:i_end, 3:i_end] = a.P[np.ix_(copied, copied)]
    cross = J_base @ a.P[:3, copied]  # B-derived rows against the copied rows
    P[np.ix_(g, np.arange(3, i_end))] = cross
    P[np.ix_(np.arange(3, i_end), g)] = cross.T
    PB = _rotate_rows(_rotate_rows(b.P, rot, nb).T, rot, nb).T  # diag(R…) P_B diag(R…)ᵀ
    P[np.ix_(g, g)] = J_base @ a.P[:3, :3] @ J_base.T + PB

    d2 = 0.0
    if len(pairs):
        ca = (ROBOT_DIM + 2 * pairs[:, 0, None] + np.arange(2)).reshape(-1)
        cb = (i_end + 2 * pairs[:, 1, None] + np.arange(2)).reshape(-1)
        PHt = P[:, cb] - P[:, ca]  # (N, 2m)
        S = PHt[cb] - PHt[ca]
        S = 0.5 * (S + S.T)
        L = np.linalg.cholesky(S)
        A = solve_triangular(L, PHt.T, lower=True)  # (2m, N)
        w = solve_triangular(L, x[ca] - x[cb], lower=True)
        x += A.T @ w
        At = np.ascontiguousarray(A.T)
        for r in range(0, N, _UPDATE_BLOCK):
            P[r : r + _UPDATE_BLOCK] -= At[r : r + _UPDATE_BLOCK] @ A
        d2 = float(w @ w)

    # Final order: robot, A's features, B's unmatched features, A's poses, B's base, B's poses.
    fa = np.arange(3, 3 + 2 * na)
    fb = (i_end + 2 * np.flatnonzero(unmatched)[:, None] + np.arange(2)).reshape(-1)
    poses = np.concatenate([np.arange(3 + 2 * na, i_end), np.arange(i_end + 2 * nb, N)])
    order = np.concatenate([np.arange(3), fa, fb, poses])
    x, P = x[order], P[np.ix_(order, order)]
    headings = np.concatenate([[2], len(order) - 3 * (len(poses) // 3) + 3 * np.arange(len(poses) // 3) + 2]).astype(np.int64)
    x[headings] = wrap_angle(x[headings])
    P = 0.5 * (P + P.T)
    labels = np.concatenate([a.labels, b.labels[unmatched]]).astype(np.int64)
    pose_labels = np.concatenate([a.pose_labels, [base_label] if keep_base else [], b.pose_labels]).astype(np.int64)
    return StochasticMap(x, P, labels, pose_labels), d2
