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
    nu = sensor.residual(z[:, None, :], z_hat[None, :, :])
    det = S[:, 0, 0] * S[:, 1, 1] - S[:, 0, 1] * S[:, 1, 0]
    a, b, d = S[:, 1, 1] / det, -S[:, 0, 1] / det, S[:, 0, 0] / det  # S⁻¹ = [[a, b], [b, d]]
    return a * nu[..., 0] ** 2 + 2.0 * b * nu[..., 0] * nu[..., 1] + d * nu[..., 1] ** 2


class NearestNeighbourAssociator(Associator):
    """Globally nearest neighbour: the assignment minimising the summed d² among gated pairs.

    Only landmarks that may be in view (predicted range within ``max_range`` plus three
    standard deviations) are candidates. A detection is matched if its assigned d² passes the
    match gate, starts a new landmark if its d² to every candidate exceeds the new-landmark
    gate, and is dropped otherwise.
    """

    name = "nn"

    def associate(self, ekf, sensor, z, ids):
        k = len(z)
        none = np.zeros(0, dtype=np.int64)
        candidates = self._candidates(ekf, sensor)
        if len(candidates) == 0:
            return Association(none, none, np.arange(k), np.full(k, -1, dtype=np.int64))
        z_hat, S, _, _ = ekf.predicted_observations(sensor, candidates)
        d2 = mahalanobis_table(sensor, z, z_hat, S)
        cost = np.where(d2 <= self.match_gate, d2, _INFEASIBLE)
        rows, cols = linear_sum_assignment(cost)
        ok = cost[rows, cols] < _INFEASIBLE
        matched_obs, matched_slots = rows[ok], candidates[cols[ok]]
        new_obs = np.flatnonzero(d2.min(axis=1) > self.new_gate)
        return Association(
            matched_obs.astype(np.int64),
            matched_slots.astype(np.int64),
            new_obs.astype(np.int64),
            np.full(len(new_obs), -1, dtype=np.int64),
        )

    @staticmethod
    def _candidates(ekf, sensor) -> np.ndarray:
        n = ekf.num_landmarks
        if n == 0:
            return np.zeros(0, dtype=np.int64)
        x, var = ekf.x, np.diagonal(ekf.P)
        delta = x[3:].reshape(-1, 2) - x[:2]
        r = np.hypot(delta[:, 0], delta[:, 1])
        spread = 3.0 * np.sqrt(var[3::2] + var[4::2] + (var[0] + var[1]))
        return np.flatnonzero(r - spread <= sensor.max_range)
