"""Nearest-neighbour association with individual-compatibility χ² gating."""

from __future__ import annotations

import numpy as np
from scipy.optimize import linear_sum_assignment

from .base import Association, Associator

__all__ = ["NearestNeighbourAssociator", "mahalanobis_table"]

_INFEASIBLE = 1e12


def mahalanobis_table(sensor, z: np.ndarray, z_hat: np.ndarray, S: np.ndarray) -> np.ndarray:
    """``(k, c)`` squared Mahalanobis distances of detections ``z (k, 2)`` to predictions
    ``z_hat (c, 2)`` with innovation covariances ``S (c, 2, 2)`` (residuals from ``sensor``)."""
    return _mahalanobis(sensor.residual(z[:, None, :], z_hat[None, :, :]), S)


def _mahalanobis(nu: np.ndarray, S: np.ndarray) -> np.ndarray:
    """``(k, c)`` ``νᵀ S⁻¹ ν`` of residuals ``nu (k, c, 2)`` with covariances ``S (c, 2, 2)`` (closed-form 2×2 inverse)."""
    det = S[:, 0, 0] * S[:, 1, 1] - S[:, 0, 1] * S[:, 1, 0]
    a, b, d = S[:, 1, 1] / det, -S[:, 0, 1] / det, S[:, 0, 0] / det  # S⁻¹ = [[a, b], [b, d]]
    nu0, nu1 = nu[..., 0], nu[..., 1]
    return a * nu0**2 + 2.0 * b * nu0 * nu1 + d * nu1**2


class NearestNeighbourAssociator(Associator):
    """Globally nearest neighbour: the assignment minimising the summed d² among gated pairs.

    Only landmarks that may be in view (predicted range within ``max_range`` plus three
    standard deviations) are candidates. A detection is matched if its assigned d² passes the
    match gate, starts a new landmark if its d² to every candidate exceeds the new-landmark
    gate, and is dropped otherwise. The matched pairs' innovations and Jacobians go with the
    decision (``Association.linearisation``), so the update does not recompute them.
    """

    name = "nn"

    def associate(self, ekf, sensor, z, ids):
        k = len(z)
        none = np.zeros(0, dtype=np.int64)
        candidates = self._candidates(ekf, sensor)
        if len(candidates) == 0:
            return Association(none, none, np.arange(k), np.full(k, -1, dtype=np.int64))
        z_hat, H, S = ekf.linearised(sensor, candidates)
        nu = sensor.residual(z[:, None, :], z_hat[None, :, :])  # (k, c, 2)
        d2 = _mahalanobis(nu, S)
        cost = np.where(d2 <= self.match_gate, d2, _INFEASIBLE)
        rows, cols = linear_sum_assignment(cost)
        ok = cost[rows, cols] < _INFEASIBLE
        matched_obs, matched = rows[ok], cols[ok]
        new_obs = np.flatnonzero(d2.min(axis=1) > self.new_gate)
        return Association(
            matched_obs.astype(np.int64, copy=False),
            candidates[matched],
            new_obs,
            np.full(len(new_obs), -1, dtype=np.int64),
            linearisation=(nu[matched_obs, matched], H[matched]),
        )

    @staticmethod
    def _candidates(ekf, sensor) -> np.ndarray:
        if ekf.num_landmarks == 0:
            return np.zeros(0, dtype=np.int64)
        x, var = ekf.x, np.diagonal(ekf.P)
        r = np.hypot(x[3::2] - x[0], x[4::2] - x[1])
        spread = var[3::2] + var[4::2] + (var[0] + var[1])
        spread = 3.0 * np.sqrt(spread)
        return np.flatnonzero(r - spread <= sensor.max_range)
