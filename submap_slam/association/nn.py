"""Nearest-neighbour association with individual-compatibility χ² gating."""

from __future__ import annotations

import numpy as np
from scipy.optimize import linear_sum_assignment

from .. import kernels
from .base import Association, Associator

__all__ = ["NearestNeighbourAssociator", "mahalanobis_table"]

_INFEASIBLE = 1e12


def mahalanobis_table(sensor, z: np.ndarray, z_hat: np.ndarray, S: np.ndarray) -> np.ndarray:
    """``(k, c)`` squared Mahalanobis distances of detections ``z (k, 2)`` to predictions
    ``z_hat (c, 2)`` with innovation covariances ``S (c, 2, 2)`` (residuals from ``sensor``)."""
    return _mahalanobis(sensor.residual(z[:, None, :], z_hat[None, :, :]), S)


def _mahalanobis(nu: np.ndarray, S: np.ndarray) -> np.ndarray:
    """``(k, c)`` ``νᵀ S⁻¹ ν`` of residuals ``nu (k, c, 2)`` with covariances ``S (c, 2, 2)`` (closed-form 2×2 inverse)."""
    return kernels.mahalanobis_table(np.ascontiguousarray(nu, dtype=float), np.ascontiguousarray(S, dtype=float))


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
        """``(c,)`` slots of the landmarks that may be in view (:meth:`~submap_slam.ekf.EKFSlam.landmarks_in_reach`)."""
        return ekf.landmarks_in_reach(sensor.max_range)
