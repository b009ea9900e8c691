"""EKF-SLAM state and filter steps, shared by the plain baseline and by every local submap.

The state is ``x = [robot pose (3); landmark 0 (2); landmark 1 (2); …]`` in one frame (the world
for the plain EKF, the submap's base frame for a submap) with a dense covariance ``P``.
Costs, for ``n`` landmarks: prediction O(n) (only the robot rows and columns change),
augmentation O(n) per new landmark, update O(n²) per observation (one batched update per step).
Storage grows by doubling, so augmenting is amortised O(n) and never copies the matrix each step.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.linalg import solve_triangular
from scipy.linalg.lapack import dpotrf as _potrf
from scipy.linalg.lapack import dtrtri as _trtri

from .geometry import wrap_angle
from .models import MotionModel, ObservationModel

__all__ = ["EKFSlam"]

ROBOT_DIM = 3
_UPDATE_BLOCK = 256  # rows of P per block of the covariance update
_DENSE_H_MAX = 256  # state size up to which the update builds H densely (benchmarks/local_step.py)
_PAIR = np.arange(2)
_ROBOT_IDX = np.arange(ROBOT_DIM)


class EKFSlam:
    """Mean and covariance of a robot pose and a growing set of point landmarks.

    Each landmark occupies a *slot* (its index in the state, 0-based) and carries an integer
    *label* (a dataset id in known-association mode, otherwise a counter) that stays fixed
    while slots are renumbered by :meth:`remove`.

    Args:
        pose: ``(3,)`` initial robot pose, in the filter's frame.
        cov: ``(3, 3)`` initial pose covariance (zeros anchor the frame).
        capacity: initial number of landmark slots to allocate (grows by doubling).
    """

    def __init__(self, pose: np.ndarray, cov: np.ndarray, capacity: int = 32):
        size = ROBOT_DIM + 2 * capacity
        self._x = np.zeros(size)
        self._P = np.zeros((size, size))
        self._x[:3] = pose
        self._P[:3, :3] = cov
        self._labels = np.zeros(capacity, dtype=np.int64)
        self.num_landmarks = 0
        self._slot_of_label: dict[int, int] = {}

    # ----------------------------------------------------------------- views
    @property
    def dim(self) -> int:
        return ROBOT_DIM + 2 * self.num_landmarks

    @property
    def x(self) -> np.ndarray:
        """``(dim,)`` state mean (a view: writes go into the filter)."""
        return self._x[: self.dim]

    @property
    def P(self) -> np.ndarray:
        """``(dim, dim)`` state covariance (a view)."""
        d = self.dim
        return self._P[:d, :d]

    @property
    def pose(self) -> np.ndarray:
        return self._x[:3].copy()

    @property
    def pose_cov(self) -> np.ndarray:
        return self._P[:3, :3].copy()

    @property
    def labels(self) -> np.ndarray:
        """``(n,)`` label of the landmark in each slot."""
        return self._labels[: self.num_landmarks]

    def slot_of(self, label: int) -> int | None:
        return self._slot_of_label.get(int(label))

    def slots_of(self, labels: np.ndarray) -> np.ndarray:
        """``(k,)`` slot of each of ``labels (k,)``, ``-1`` where no landmark has that label."""
        get = self._slot_of_label.get
        return np.array([get(label, -1) for label in np.asarray(labels).tolist()], dtype=np.int64)

    def landmarks(self) -> np.ndarray:
        """``(n, 2)`` landmark positions (a copy)."""
        return self._x[3 : self.dim].reshape(-1, 2).copy()

    def landmark_covs(self, slots: np.ndarray | None = None) -> np.ndarray:
        """``(m, 2, 2)`` marginal covariances of the landmarks in ``slots`` (default all)."""
        if slots is None:
            slots = np.arange(self.num_landmarks)
        idx = ROBOT_DIM + 2 * np.asarray(slots)[:, None] + np.arange(2)
        return self._P[idx[:, :, None], idx[:, None, :]]

    def robot_landmark_covs(self, slots: np.ndarray) -> np.ndarray:
        """``(m, 3, 2)`` cross-covariances between the robot and the landmarks in ``slots``."""
        idx = ROBOT_DIM + 2 * np.asarray(slots)[:, None] + np.arange(2)
        return np.moveaxis(self._P[:3][:, idx], 1, 0)

    # ----------------------------------------------------------------- steps
    def predict(self, motion: MotionModel, u: np.ndarray, dt: float, Q: np.ndarray) -> None:
        """Propagate the robot through one control; O(n): only robot rows/columns change.

        ``P_rr ← G P_rr Gᵀ + V Q Vᵀ``, ``P_rm ← G P_rm``.
        """
        d = self.dim
        x_r = self._x[:3]
        G, V = motion.jacobians(x_r, u, dt)
        self._x[:3] = motion.predict(x_r, u, dt)
        P = self._P
        rows = G @ P[:3, :d]  # (3, d): G P_rr and G P_rm
        P_rr = rows[:, :3] @ G.T + V @ Q @ V.T
        P[:3, :d] = rows
        P[3:d, :3] = rows[:, 3:].T
        P[:3, :3] = 0.5 * (P_rr + P_rr.T)

    def predicted_observations(
        self, sensor: ObservationModel, slots: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Predicted measurements of landmarks ``slots`` and their innovation covariances.

        Returns ``(z_hat (m, 2), S (m, 2, 2), H_pose (m, 2, 3), H_landmark (m, 2, 2))`` where
        ``S = H P₅ Hᵀ + R`` with ``P₅`` the 5×5 block of ``P`` at the robot and the landmark.
        """
        slots = np.asarray(slots, dtype=np.int64)
        idx = np.empty((len(slots), 5), dtype=np.int64)
        idx[:, :3] = _ROBOT_IDX
        idx[:, 3:] = (ROBOT_DIM + 2 * slots)[:, None] + _PAIR
        z_hat, H = sensor.linearise(self._x[:3], self._x[idx[:, 3:]])
        P5 = self._P[idx[:, :, None], idx[:, None, :]]  # (m, 5, 5)
        S = H @ P5 @ np.swapaxes(H, 1, 2) + sensor.R
        return z_hat, S, H[:, :, :3], H[:, :, 3:]

    def update(self, sensor: ObservationModel, slots: np.ndarray, z: np.ndarray) -> float:
        """One batched EKF update with measurements ``z (m, 2)`` of landmarks ``slots (m,)``.

        H has non-zeros only at the robot and at each observation's landmark: below
        ``_DENSE_H_MAX`` state entries (local submaps) it is scattered into a dense ``(2m, d)``
        array and ``P Hᵀ`` is one matrix product (fewest array operations); above, ``P Hᵀ`` is
        gathered from the robot columns and the observed landmarks' columns only (O(d·m)).
        The gain comes from a Cholesky factor of S (its lower triangle); ``P ← P − (PHᵀ L⁻ᵀ)(PHᵀ L⁻ᵀ)ᵀ``,
        the symmetric form, keeps P symmetric (to rounding) and positive semi-definite.
        Returns the normalised innovation squared ``νᵀ S⁻¹ ν`` (χ² with 2m dof).

        Raises:
            numpy.linalg.LinAlgError: S is not positive definite or the innovation is not
                finite; the state is then unchanged.
        """
        slots = np.asarray(slots, dtype=np.int64)
        m = len(slots)
        if m == 0:
            return 0.0
        d = self.dim
        P = self._P[:d, :d]
        cols = (ROBOT_DIM + 2 * slots)[:, None] + _PAIR  # (m, 2) state indices
        z_hat, H5 = sensor.linearise(self._x[:3], self._x[cols])
        nu = sensor.residual(z, z_hat).reshape(-1)
        if d <= _DENSE_H_MAX:
            H = np.zeros((2 * m, d))
            H.reshape(m, 2, d)[:, :, :3] = H5[:, :, :3]
            # the landmark block of observation i: rows 2i, 2i+1, columns 3+2·slot, +1
            H.reshape(-1)[(2 * d * np.arange(m) + cols[:, 0])[:, None] + (0, 1, d, d + 1)] = H5[:, :, 3:].reshape(m, 4)
            PHt = P @ H.T  # (d, 2m)
            S = H @ PHt
        else:
            H_p, H_l = H5[:, :, :3].reshape(2 * m, 3), H5[:, :, 3:]
            PHt = P[:, :3] @ H_p.T + np.einsum("dmj,mkj->dmk", P[:, cols], H_l).reshape(d, 2 * m)
            S = H_p @ PHt[:3] + np.einsum("mkj,mjn->mkn", H_l, PHt[cols]).reshape(2 * m, 2 * m)
        # + R on the 2×2 diagonal blocks (flat indices); only the lower triangle of S is read below
        S.reshape(-1)[(2 * m + 1) * 2 * np.arange(m)[:, None] + (0, 1, 2 * m, 2 * m + 1)] += sensor.R.reshape(-1)
        L, info = _potrf(S, lower=1, clean=1, overwrite_a=1)
        if info != 0:
            raise np.linalg.LinAlgError("innovation covariance S is not positive definite")
        # L⁻¹ explicitly (LAPACK trtri) then products: at 2m ≈ 24 rows the triangular solve
        # (trtrs/trsm) of this BLAS takes ~10× longer than trtri plus one gemm.
        L_inv, info = _trtri(L, lower=1, overwrite_c=1)
        A = L_inv @ PHt.T  # (2m, d) = L⁻¹ H P
        w = L_inv @ nu
        nis = float(w @ w)
        if info != 0 or not math.isfinite(nis):
            raise np.linalg.LinAlgError("EKF update: singular Cholesky factor or non-finite innovation")
        self._x[:d] += A.T @ w
        self._x[2] = wrap_angle(self._x[2])
        if d <= _UPDATE_BLOCK:
            P -= A.T @ A
            return nis
        # P -= AᵀA by row blocks: numpy would compute AᵀA with syrk and then mirror it in a slow
        # strided loop, plus allocate a d×d temporary; block-wise gemm is 2–2.5× faster at
        # d = 2000–4000 and needs only a 256×d temporary. Symmetric to rounding (≈1e-16).
        At = np.ascontiguousarray(A.T)
        for r in range(0, d, _UPDATE_BLOCK):
            P[r : r + _UPDATE_BLOCK] -= At[r : r + _UPDATE_BLOCK] @ A
        return nis

    def augment(self, sensor: ObservationModel, z: np.ndarray, labels: np.ndarray) -> np.ndarray:
        """Add landmarks initialised from measurements ``z (k, 2)``; returns their new slots.

        ``l = g(x_r, z)``; ``P_ln = G_p P_r·`` and ``P_nn = G_p P_rr G_pᵀ + G_z R G_zᵀ``
        (with the cross terms between landmarks added in the same step). O(k·n).
        """
        k = len(z)
        if k == 0:
            return np.zeros(0, dtype=np.int64)
        self._reserve(self.num_landmarks + k)
        d = self.dim
        pose = self._x[:3]
        G_p, G_z = sensor.inverse_jacobians(pose, z)
        A = G_p.reshape(2 * k, 3)
        new = slice(d, d + 2 * k)
        P = self._P
        self._x[new] = sensor.inverse(pose, z).reshape(-1)
        P[new, :d] = A @ P[:3, :d]
        P[:d, new] = P[new, :d].T
        block = A @ P[:3, :3] @ A.T
        noise = G_z @ sensor.R @ np.swapaxes(G_z, 1, 2)  # (k, 2, 2)
        idx = np.arange(2 * k).reshape(k, 2)
        block[idx[:, :, None], idx[:, None, :]] += noise
        P[new, new] = 0.5 * (block + block.T)
        slots = np.arange(self.num_landmarks, self.num_landmarks + k)
        self._labels[slots] = labels
        for slot, label in zip(slots.tolist(), np.asarray(labels).tolist()):
            self._slot_of_label[label] = slot
        self.num_landmarks += k
        return slots

    def merge(self, keep: int, drop: int) -> float:
        """Landmarks in slots ``keep`` and ``drop`` are one object: condition on ``l_keep − l_drop = 0``
        (an exact linear observation, one EKF update) and delete ``drop``.

        Returns the statistic ``d² = Δᵀ S⁻¹ Δ`` of ``Δ = l_keep − l_drop`` with
        ``S = P_kk + P_dd − P_kd − P_dk`` (χ²₂ when they are one object).
        """
        d = self.dim
        P = self._P[:d, :d]
        k = ROBOT_DIM + 2 * keep + np.arange(2)
        r = ROBOT_DIM + 2 * drop + np.arange(2)
        delta = self._x[k] - self._x[r]
        PHt = P[:, k] - P[:, r]  # (d, 2)
        S = PHt[k] - PHt[r]
        S = 0.5 * (S + S.T)
        L = np.linalg.cholesky(S)
        A = solve_triangular(L, PHt.T, lower=True)  # (2, d)
        w = solve_triangular(L, -delta, lower=True)
        self._x[:d] += A.T @ w
        self._x[2] = wrap_angle(self._x[2])
        P -= A.T @ A
        self.remove(np.array([drop]))
        return float(w @ w)

    def remove(self, slots: np.ndarray) -> None:
        """Delete the landmarks in ``slots``; later slots are renumbered (labels are kept)."""
        slots = np.unique(np.asarray(slots, dtype=np.int64))
        if len(slots) == 0:
            return
        keep_lm = np.ones(self.num_landmarks, dtype=bool)
        keep_lm[slots] = False
        keep = np.concatenate([np.ones(3, dtype=bool), np.repeat(keep_lm, 2)])
        idx = np.flatnonzero(keep)
        d_new = len(idx)
        self._x[:d_new] = self._x[idx]
        self._P[:d_new, :d_new] = self._P[np.ix_(idx, idx)]
        labels = self.labels[keep_lm].copy()
        self.num_landmarks = len(labels)
        self._labels[: self.num_landmarks] = labels
        self._slot_of_label = {label: slot for slot, label in enumerate(labels.tolist())}

    def _reserve(self, num_landmarks: int) -> None:
        capacity = len(self._labels)
        if num_landmarks <= capacity:
            return
        new_capacity = max(num_landmarks, 2 * capacity)
        size = ROBOT_DIM + 2 * new_capacity
        d = self.dim
        x = np.zeros(size)
        x[:d] = self._x[:d]
        P = np.zeros((size, size))
        P[:d, :d] = self._P[:d, :d]
        labels = np.zeros(new_capacity, dtype=np.int64)
        labels[: self.num_landmarks] = self.labels
        self._x, self._P, self._labels = x, P, labels
