"""Compiled (numba) loops of the local EKF step: predict, the batched update, augmentation, the
range-bearing sensor model and nearest neighbour's tables.

At the state sizes of a local submap (d ≲ 250) the arithmetic of a step is a few ten thousand
flops; as numpy calls it costs ~75 calls of 1–2.5 µs each (``docs/speed-local.md``). Each function
here is one call that does a whole step's algebra on the filter's buffers in place, with H's
structure written into the loops: an observation touches the robot (state indices 0–2) and its
own landmark's two entries only.

Conventions: ``P`` is the filter's whole covariance buffer ``(D, D)`` (C order, ``D`` its
capacity) of which the leading ``d × d`` block is the state; ``x`` the mean buffer ``(D,)``.
Angles in radians, positions in metres. Compiled on first use for each argument type and cached
next to this file (``cache=True``): a few seconds once per machine, ~0.25 s to load in a process.
The functions that replace numpy formulas elementwise (sensor model, residual wrap, Mahalanobis
table, candidate test) give bitwise the same results; the others reorder sums (last bits).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

__all__ = [
    "predict",
    "update",
    "augment",
    "innovation_covariances",
    "range_bearing_linearise",
    "range_bearing_innovation",
    "wrap_bearings",
    "mahalanobis_table",
    "landmarks_in_reach",
]


@njit(cache=True)
def predict(P, d, G, V, Q):
    """``P_rr ← G P_rr Gᵀ + V Q Vᵀ`` (symmetrised), ``P_rm ← G P_rm`` in place.

    Args:
        P: ``(D, D)`` covariance buffer; the leading ``d × d`` block changes in its robot rows
            and columns only.
        d: state size.
        G: ``(3, 3)`` motion Jacobian in the pose; V: ``(3, q)`` in the control; Q: ``(q, q)``.
    """
    rows = np.empty((3, d))
    for i in range(3):
        for j in range(d):
            rows[i, j] = G[i, 0] * P[0, j] + G[i, 1] * P[1, j] + G[i, 2] * P[2, j]
    q = V.shape[1]
    VQ = np.zeros((3, q))
    for i in range(3):
        for a in range(q):
            for b in range(q):
                VQ[i, a] += V[i, b] * Q[b, a]
    P_rr = np.empty((3, 3))
    for i in range(3):
        for j in range(3):
            s = rows[i, 0] * G[j, 0] + rows[i, 1] * G[j, 1] + rows[i, 2] * G[j, 2]
            t = 0.0
            for a in range(q):
                t += VQ[i, a] * V[j, a]
            P_rr[i, j] = s + t
    for i in range(3):
        for j in range(3, d):
            P[i, j] = rows[i, j]
            P[j, i] = rows[i, j]
    for i in range(3):
        for j in range(3):
            P[i, j] = 0.5 * (P_rr[i, j] + P_rr[j, i])


@njit(cache=True)
def update(x, P, d, cols, nu, H, R):
    """One batched EKF update in place; returns the NIS ``νᵀ S⁻¹ ν``, or NaN with ``x`` and ``P``
    untouched when S is not positive definite or the innovation is not finite.

    With ``HP = H P`` (``(2m, d)``, from the robot rows and each observation's landmark rows),
    ``S = HP Hᵀ + diag(R, …, R)`` (its lower triangle), its Cholesky factor ``L``, ``A = L⁻¹ HP``
    and ``w = L⁻¹ ν``: ``x ← x + Aᵀw``, ``P ← P − AᵀA`` (from AᵀA's upper triangle: P stays exactly
    symmetric). The heading ``x[2]`` is not wrapped here.

    Args:
        x: ``(D,)`` mean buffer; P: ``(D, D)`` covariance buffer; d: state size.
        cols: ``(m, 2)`` state indices of each observation's landmark.
        nu: ``(m, 2)`` innovations; H: ``(m, 2, 5)`` Jacobians ``[H_pose | H_landmark]``.
        R: ``(2, 2)`` measurement noise covariance.
    """
    m = cols.shape[0]
    n = 2 * m
    HP = np.empty((n, d))
    for i in range(m):
        c0, c1 = cols[i, 0], cols[i, 1]
        for k in range(2):
            a = 2 * i + k
            h0, h1, h2, h3, h4 = H[i, k, 0], H[i, k, 1], H[i, k, 2], H[i, k, 3], H[i, k, 4]
            for j in range(d):
                HP[a, j] = h0 * P[0, j] + h1 * P[1, j] + h2 * P[2, j] + h3 * P[c0, j] + h4 * P[c1, j]
    L = np.zeros((n, n))  # S's lower triangle, then its Cholesky factor in place
    for a in range(n):
        for b in range(a + 1):
            i, k = b // 2, b % 2
            c0, c1 = cols[i, 0], cols[i, 1]
            L[a, b] = (HP[a, 0] * H[i, k, 0] + HP[a, 1] * H[i, k, 1] + HP[a, 2] * H[i, k, 2]
                       + HP[a, c0] * H[i, k, 3] + HP[a, c1] * H[i, k, 4])
            if i == a // 2:
                L[a, b] += R[a % 2, k]
    for a in range(n):
        for b in range(a + 1):
            s = L[a, b]
            for c in range(b):
                s -= L[a, c] * L[b, c]
            if b < a:
                L[a, b] = s / L[b, b]
            elif s > 0.0:
                L[a, a] = math.sqrt(s)
            else:
                return math.nan  # not positive definite (or not finite)
    A = HP  # forward substitution in place: row a of A from rows 0 … a − 1
    w = np.empty(n)
    nis = 0.0
    for a in range(n):
        s = nu[a // 2, a % 2]
        for b in range(a):
            f = L[a, b]
            s -= f * w[b]
            for j in range(d):
                A[a, j] -= f * A[b, j]
        inv = 1.0 / L[a, a]
        w[a] = s * inv
        for j in range(d):
            A[a, j] *= inv
        nis += w[a] * w[a]
    if not math.isfinite(nis):
        return math.nan
    for a in range(n):
        for j in range(d):
            x[j] += A[a, j] * w[a]
    M = A.T @ A  # BLAS (gemm): faster than loops here; its upper triangle serves both halves
    for i in range(d):
        for j in range(i, d):
            P[i, j] -= M[i, j]
            P[j, i] = P[i, j]
    return nis


@njit(cache=True)
def augment(P, d, G_p, G_z, R):
    """Covariances of ``k`` new landmarks ``l = g(x_r, z)`` appended at state indices ``d … d + 2k − 1``.

    ``P_ln = G_p P_r·`` (cross-covariances with the robot and the old landmarks, both triangles),
    ``P_nn = G_p P_rr G_pᵀ + G_z R G_zᵀ`` on each new landmark's own block (symmetrised).

    Args:
        P: ``(D, D)`` covariance buffer with room for ``d + 2k`` entries.
        d: state size before; G_p: ``(k, 2, 3)`` Jacobians in the pose; G_z: ``(k, 2, 2)`` in the
            measurement; R: ``(2, 2)`` measurement noise covariance.
    """
    k = G_p.shape[0]
    rows = np.empty((2 * k, d))
    for a in range(2 * k):
        g0, g1, g2 = G_p[a // 2, a % 2, 0], G_p[a // 2, a % 2, 1], G_p[a // 2, a % 2, 2]
        for j in range(d):
            rows[a, j] = g0 * P[0, j] + g1 * P[1, j] + g2 * P[2, j]
    block = np.empty((2 * k, 2 * k))
    for a in range(2 * k):
        for b in range(2 * k):
            block[a, b] = (rows[a, 0] * G_p[b // 2, b % 2, 0] + rows[a, 1] * G_p[b // 2, b % 2, 1]
                           + rows[a, 2] * G_p[b // 2, b % 2, 2])
    for i in range(k):
        for r in range(2):
            for c in range(2):
                s = 0.0
                for p in range(2):
                    for q in range(2):
                        s += G_z[i, r, p] * R[p, q] * G_z[i, c, q]
                block[2 * i + r, 2 * i + c] += s
    for a in range(2 * k):
        for j in range(d):
            P[d + a, j] = rows[a, j]
            P[j, d + a] = rows[a, j]
        for b in range(2 * k):
            P[d + a, d + b] = 0.5 * (block[a, b] + block[b, a])


@njit(cache=True)
def innovation_covariances(P, idx, H, R):
    """``S = H P₅ Hᵀ + R`` ``(c, 2, 2)`` of ``c`` predicted observations, ``P₅`` the 5×5 block of
    ``P`` at each one's state indices ``idx (c, 5)`` (robot, landmark) and ``H (c, 2, 5)``."""
    c = idx.shape[0]
    S = np.empty((c, 2, 2))
    HP = np.empty((2, 5))
    for t in range(c):
        for k in range(2):
            for j in range(5):
                s = 0.0
                for i in range(5):
                    s += H[t, k, i] * P[idx[t, i], idx[t, j]]
                HP[k, j] = s
        for k in range(2):
            for l in range(2):
                s = 0.0
                for j in range(5):
                    s += HP[k, j] * H[t, l, j]
                S[t, k, l] = s + R[k, l]
    return S


@njit(cache=True)
def _wrap(angle):
    """``angle`` (rad) wrapped to ``[-π, π)``: the arithmetic of :func:`submap_slam.geometry.wrap_angle`."""
    wrapped = np.fmod(angle + math.pi, 2.0 * math.pi)
    if wrapped < 0.0:
        wrapped += 2.0 * math.pi
    wrapped -= math.pi
    return -math.pi if wrapped >= math.pi else wrapped


@njit(cache=True)
def wrap_bearings(nu):
    """Wraps the bearings ``nu[:, 1]`` of ``nu (M, 2)`` to ``[-π, π)`` in place."""
    for i in range(nu.shape[0]):
        nu[i, 1] = _wrap(nu[i, 1])


@njit(cache=True)
def _range_bearing_jacobian(dx, dy, H):
    """Writes ``[H_pose | H_landmark]`` ``(2, 5)`` of ``[r, β]`` at the offset ``(dx, dy) = l − p``
    into ``H``; returns the range ``r``."""
    q = dx * dx + dy * dy
    r = math.sqrt(q)
    H[0, 3], H[0, 4] = dx / r, dy / r
    H[1, 3], H[1, 4] = -(dy / q), dx / q
    H[0, 0], H[0, 1], H[0, 2] = -H[0, 3], -H[0, 4], 0.0
    H[1, 0], H[1, 1], H[1, 2] = -H[1, 3], -H[1, 4], -1.0
    return r


@njit(cache=True)
def range_bearing_linearise(pose, landmarks):
    """``(z_hat (M, 2), H (M, 2, 5))`` of the range-bearing sensor at ``pose (3,)`` for
    ``landmarks (M, 2)`` (:meth:`submap_slam.models.RangeBearingSensor.linearise`)."""
    m = landmarks.shape[0]
    z_hat = np.empty((m, 2))
    H = np.empty((m, 2, 5))
    for i in range(m):
        dx, dy = landmarks[i, 0] - pose[0], landmarks[i, 1] - pose[1]
        z_hat[i, 0] = _range_bearing_jacobian(dx, dy, H[i])
        z_hat[i, 1] = _wrap(math.atan2(dy, dx) - pose[2])
    return z_hat, H


@njit(cache=True)
def range_bearing_innovation(pose, z, landmarks):
    """``(ν = z − h (M, 2), H (M, 2, 5))`` of the range-bearing sensor at ``pose (3,)`` for
    measurements ``z (M, 2)`` of ``landmarks (M, 2)``, the bearing wrapped once
    (:meth:`submap_slam.models.RangeBearingSensor.innovation`)."""
    m = landmarks.shape[0]
    nu = np.empty((m, 2))
    H = np.empty((m, 2, 5))
    for i in range(m):
        dx, dy = landmarks[i, 0] - pose[0], landmarks[i, 1] - pose[1]
        nu[i, 0] = z[i, 0] - _range_bearing_jacobian(dx, dy, H[i])
        nu[i, 1] = _wrap(z[i, 1] - math.atan2(dy, dx) + pose[2])
    return nu, H


@njit(cache=True)
def mahalanobis_table(nu, S):
    """``(k, c)`` squared Mahalanobis distances ``νᵀ S⁻¹ ν`` of residuals ``nu (k, c, 2)`` with
    covariances ``S (c, 2, 2)``, by the closed-form 2×2 inverse ``S⁻¹ = [[a, b], [b, e]]``."""
    k, c = nu.shape[0], nu.shape[1]
    d2 = np.empty((k, c))
    for j in range(c):
        det = S[j, 0, 0] * S[j, 1, 1] - S[j, 0, 1] * S[j, 1, 0]
        a, b, e = S[j, 1, 1] / det, -S[j, 0, 1] / det, S[j, 0, 0] / det
        for i in range(k):
            n0, n1 = nu[i, j, 0], nu[i, j, 1]
            d2[i, j] = a * n0**2 + 2.0 * b * n0 * n1 + e * n1**2
    return d2


@njit(cache=True)
def landmarks_in_reach(x, P, d, max_range):
    """``(c,)`` slots of the landmarks whose distance from the robot, less three standard
    deviations (``3 √(σ²_lx + σ²_ly + σ²_rx + σ²_ry)``), is within ``max_range`` (m).

    Args:
        x: ``(D,)`` mean buffer; P: ``(D, D)`` covariance buffer; d: state size.
    """
    n = (d - 3) // 2
    slots = np.empty(n, dtype=np.int64)
    count = 0
    robot = P[0, 0] + P[1, 1]
    for s in range(n):
        i = 3 + 2 * s
        r = math.hypot(x[i] - x[0], x[i + 1] - x[1])
        if r - 3.0 * math.sqrt(P[i, i] + P[i + 1, i + 1] + robot) <= max_range:
            slots[count] = s
            count += 1
    return slots[:count]
