"""EKF-SLAM state and filter steps, shared by the plain baseline and by every local submap.

The state is ``x = [robot pose (3); landmark 0 (2); landmark 1 (2); …]`` in one frame (the world
for the plain EKF, the submap's base frame for a submap) with a dense covariance ``P``.
Costs, for ``n`` landmarks: prediction O(n) (only the robot rows and columns change),
augmentation O(n) per new landmark, update O(n²) per observation (one batched update per step).
Storage grows by doubling, so augmenting is amortised O(n) and never copies the matrix each step.
Predict, augment and the update of a state of at most ``_KERNEL_MAX`` entries (every local submap)
are each one compiled call (:mod:`submap_slam.kernels`) on the filter's buffers.
"""

from __future__ import annotations

import math
from collections.abc import Mapping

import numpy as np
from scipy.linalg import solve_triangular
from scipy.linalg.lapack import dpotrf as _potrf
from scipy.linalg.lapack import dtrtri as _trtri

from . import kernels
from .geometry import wrap_angle
from .models import MotionModel, ObservationModel

__all__ = ["EKFSlam"]

ROBOT_DIM = 3
_UPDATE_BLOCK = 256  # rows of P per block of the covariance update
_KERNEL_MAX = 256  # state size up to which the update is the compiled kernel (docs/speed-local.md)
_PAIR = np.arange(2)


def _state_indices(capacity: int) -> np.ndarray:
    """``(capacity, 5)`` state indices ``[0, 1, 2, 3 + 2s, 4 + 2s]`` of the robot and slot ``s``'s landmark."""
    idx = np.empty((capacity, 5), dtype=np.int64)
    idx[:, :ROBOT_DIM] = np.arange(ROBOT_DIM)
    idx[:, ROBOT_DIM:] = ROBOT_DIM + 2 * np.arange(capacity)[:, None] + _PAIR
    return idx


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
        self._idx = _state_indices(capacity)  # (capacity, 5): robot and landmark indices of each slot
        self._cols = self._idx[:, ROBOT_DIM:].copy()  # (capacity, 2): the landmark's
        self.num_landmarks = 0
        self._slot_of_label: dict[int, int] = {}
        self._noise: dict[int, tuple[np.ndarray, np.ndarray]] = {}  # m → (R, diag(R, …, R)): _noise_blocks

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

    @property
    def slot_of_label(self) -> Mapping[int, int]:
        """Label → slot of every landmark: the filter's own dict, kept current by it (read it, do not change it)."""
        return self._slot_of_label

    def slots_of(self, labels: np.ndarray) -> np.ndarray:
        """``(k,)`` slot of each of ``labels (k,)``, ``-1`` where no landmark has that label."""
        get = self._slot_of_label.get
        return np.array([get(label, -1) for label in np.asarray(labels).tolist()], dtype=np.int64)

    def landmarks(self) -> np.ndarray:
        """``(n, 2)`` landmark positions (a copy)."""
        return self._x[3 : self.dim].reshape(-1, 2).copy()

    def landmarks_in_reach(self, max_range: float) -> np.ndarray:
        """``(c,)`` slots of the landmarks whose distance from the robot less three standard
        deviations (``3 √(σ²_lx + σ²_ly + σ²_rx + σ²_ry)``) is at most ``max_range`` (m)."""
        return kernels.landmarks_in_reach(self._x, self._P, self.dim, float(max_range))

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
        pose, G, V = motion.propagate(self._x[:3], u, dt)
        self._x[:3] = pose
        kernels.predict(self._P, self.dim, G, V, Q)

    def predicted_observations(
        self, sensor: ObservationModel, slots: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Predicted measurements of landmarks ``slots`` and their innovation covariances.

        Returns ``(z_hat (m, 2), S (m, 2, 2), H_pose (m, 2, 3), H_landmark (m, 2, 2))`` where
        ``S = H P₅ Hᵀ + R`` with ``P₅`` the 5×5 block of ``P`` at the robot and the landmark.
        """
        z_hat, H, S = self.linearised(sensor, slots)
        return z_hat, S, H[:, :, :3], H[:, :, 3:]

    def linearised(self, sensor: ObservationModel, slots: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """:meth:`predicted_observations` with the Jacobian in one piece: ``(z_hat (m, 2),
        H = [H_pose | H_landmark] (m, 2, 5), S (m, 2, 2))``."""
        idx = self._idx[slots]  # (m, 5)
        z_hat, H = sensor.linearise(self._x[:3], self._x[idx[:, ROBOT_DIM:]])
        return z_hat, H, kernels.innovation_covariances(self._P, idx, H, sensor.R)

    def update(
        self,
        sensor: ObservationModel,
        slots: np.ndarray,
        z: np.ndarray,
        linearisation: tuple[np.ndarray, np.ndarray] | None = None,
    ) -> float:
        """One batched EKF update with measurements ``z (m, 2)`` of landmarks ``slots (m,)``.

        ``linearisation``: the innovations ``ν (m, 2)`` and Jacobians ``H (m, 2, 5)`` of these
        pairs at the current state (as :meth:`linearised` and the sensor's ``residual`` give them,
        e.g. computed by the association), so that the sensor model is not evaluated twice;
        ``None``: computed here (``sensor.innovation``).

        H has non-zeros only at the robot and at each observation's landmark, and ``H P`` is
        taken from those rows of P only (O(d·m)). The gain comes from a Cholesky factor ``L`` of
        S (its lower triangle): with ``A = L⁻¹ H P`` and ``w = L⁻¹ ν``, ``x ← x + Aᵀw`` and
        ``P ← P − AᵀA`` (the symmetric form keeps P symmetric and positive semi-definite). Up to
        ``_KERNEL_MAX`` state entries (local submaps) this is one compiled call
        (:func:`submap_slam.kernels.update`); above, numpy and LAPACK with ``P −= AᵀA`` by row
        blocks. Returns the normalised innovation squared ``νᵀ S⁻¹ ν = wᵀw`` (χ² with 2m dof).

        Raises:
            numpy.linalg.LinAlgError: S is not positive definite or the innovation is not
                finite; the state is then unchanged.
        """
        m = len(slots)
        if m == 0:
            return 0.0
        d = self.dim
        cols = self._cols[slots]  # (m, 2) state indices of the landmarks
        nu, H5 = sensor.innovation(self._x[:3], z, self._x[cols]) if linearisation is None else linearisation
        if d > _KERNEL_MAX:
            return self._update_gathered(sensor, cols, nu, H5)
        nis = kernels.update(self._x, self._P, d, cols, nu, H5, sensor.R)
        if math.isnan(nis):
            raise np.linalg.LinAlgError("EKF update: S is not positive definite or the innovation is not finite")
        self._x[2] = wrap_angle(self._x[2])
        return nis

    def _update_gathered(self, sensor: ObservationModel, cols: np.ndarray, nu: np.ndarray, H5: np.ndarray) -> float:
        """:meth:`update` above ``_KERNEL_MAX``, given the landmarks' state indices ``cols (m, 2)``,
        innovations ``nu (m, 2)`` and Jacobians ``H5 (m, 2, 5)``: ``P Hᵀ`` from the robot columns and
        the observed landmarks' columns only (O(d·m)) and ``P −= AᵀA`` by row blocks."""
        m, d = len(cols), self.dim
        P = self._P[:d, :d]
        H_p, H_l = H5[:, :, :3].reshape(2 * m, 3), H5[:, :, 3:]
        B = np.empty((d + 1, 2 * m))
        B[:d] = P[:, :3] @ H_p.T + np.einsum("dmj,mkj->dmk", P[:, cols], H_l).reshape(d, 2 * m)
        B[d] = nu.reshape(-1)
        S = H_p @ B[:3, :] + np.einsum("mkj,mjn->mkn", H_l, B[cols]).reshape(2 * m, 2 * m)
        S += self._noise_blocks(sensor.R, m)
        Aw = _whitened(S, B)
        A, w = Aw[:, :d], Aw[:, d]
        nis = float(w @ w)
        if not math.isfinite(nis):
            raise np.linalg.LinAlgError("EKF update: non-finite innovation")
        self._x[:d] += A.T @ w
        self._x[2] = wrap_angle(self._x[2])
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
        n = self.num_landmarks
        self._reserve(n + k)
        d = self.dim
        xy, G_p, G_z = sensor.initialise(self._x[:3], z)
        self._x[d : d + 2 * k] = xy.reshape(-1)
        kernels.augment(self._P, d, G_p, G_z, sensor.R)
        self._labels[n : n + k] = labels
        self._slot_of_label.update(zip(np.asarray(labels).tolist(), range(n, n + k)))
        self.num_landmarks = n + k
        return np.arange(n, n + k)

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
        self._slot_of_label.clear()
        self._slot_of_label.update((label, slot) for slot, label in enumerate(labels.tolist()))

    def _noise_blocks(self, R: np.ndarray, m: int) -> np.ndarray:
        """``(2m, 2m)`` block-diagonal ``diag(R, …, R)`` (read-only), kept per ``m`` while the
        sensor's ``R`` (one read-only array per sensor) stays the same object."""
        hit = self._noise.get(m)
        if hit is None or hit[0] is not R:
            blocks = np.kron(np.eye(m), R)
            blocks.flags.writeable = False
            hit = self._noise[m] = (R, blocks)
        return hit[1]

    def _reserve(self, num_landmarks: int) -> None:
        """Grow the storage (doubling) so that it holds ``num_landmarks`` landmarks."""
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
        self._x, self._P, self._labels, self._idx = x, P, labels, _state_indices(new_capacity)
        self._cols = self._idx[:, ROBOT_DIM:].copy()


def _whitened(S: np.ndarray, B: np.ndarray) -> np.ndarray:
    """``L⁻¹ Bᵀ`` for the Cholesky factor ``L`` of the lower triangle of ``S (n, n)`` (overwritten)
    and ``B (·, n)``.

    ``L⁻¹`` explicitly (LAPACK ``trtri``) and one product: at n ≈ 24 rows the triangular solve
    (``trtrs``/``trsm``) of this BLAS takes ~10× longer than ``trtri`` plus one gemm.

    Raises:
        numpy.linalg.LinAlgError: ``S`` is not positive definite (or not finite).
    """
    L, info = _potrf(S, lower=1, clean=1, overwrite_a=1)
    if info != 0:
        raise np.linalg.LinAlgError("innovation covariance S is not positive definite")
    L_inv, info = _trtri(L, lower=1, overwrite_c=1)
    if info != 0:
        raise np.linalg.LinAlgError("EKF update: singular Cholesky factor")
    return L_inv @ B.T

