"""The factors of the full landmark SLAM problem, written once.

The batch solver (:mod:`.batch`), iSAM2 (:mod:`.isam2`, which inherits the batch
solver's graph), the submap refinement and smoothing (:mod:`.smoothing`) and the landmark edges
of graph files (:mod:`.pose_graph_solver`) build their robot and detection factors here, so all
of them minimise the same objective with the same noise models:

* :func:`pose_prior_factor`: the prior on the first pose;
* :func:`odometry_factor`: one ``BetweenFactorPose2`` per step;
* :func:`detection_factors`: the factors of detections with known landmarks — one
  ``BearingRangeFactor2D`` per detection of a :class:`~submap_slam.models.RangeBearingSensor`,
  one :func:`cartesian_factor` for all detections of a :class:`~submap_slam.models.CartesianSensor`
  (callers give it consecutive scans of about :data:`CARTESIAN_GROUP_SIZE` detections);
  their noise is :func:`measurement_noise`;
* :func:`cartesian_delta_factors`: the same exact Cartesian error, one compiled
  ``gtsam_unstable.DeltaFactor`` per detection (shipped in the ``gtsam`` wheel), for solvers that
  relinearise often (iSAM2), where every call of a Python factor costs;
* :func:`cartesian_bearing_range_factors`: Cartesian detections as built-in ``BearingRangeFactor2D``
  with the Cartesian noise propagated to first order (an approximation, see there).

Noise models all come from :func:`~.conversions.gaussian`: the step covariances regularised
(from ``(v, ω)`` controls they are rank 2), the sensor's ``R`` and the prior exact (full
matrices: a sensor with correlated noise keeps its correlation).
"""

from __future__ import annotations

from collections.abc import Sequence

import gtsam
import gtsam_unstable
import numpy as np

from ..models import CartesianSensor
from .conversions import gaussian, pose_cov_world_to_body, to_pose2

__all__ = ["CARTESIAN_GROUP_SIZE", "MIN_BEARING_RANGE", "pose_prior_factor", "odometry_factor", "measurement_noise",
           "detection_factors", "cartesian_factor", "cartesian_delta_factors", "cartesian_bearing_range_factors",
           "CARTESIAN_MODELS", "cartesian_detection_factors"]

CARTESIAN_GROUP_SIZE = 32
"""Detections (whole scans, consecutive) per Cartesian factor where the caller has no setting of its
own. Each call of a Python factor has a fixed cost whatever its size (numpy overhead: about 0.2 ms
for one detection on a busy 2-core machine; inside GTSAM's optimisers also a copy of all the
values), so few large factors are cheaper than one per detection; a group densely couples its
poses and landmarks in the elimination, which stays cheap for groups of tens of detections."""


MIN_BEARING_RANGE = 1e-3
"""m: a Cartesian detection closer to the robot than this keeps the exact Cartesian factor in
:func:`cartesian_bearing_range_factors` (its bearing is undefined at the robot)."""


def pose_prior_factor(key: int, pose: np.ndarray, cov_world: np.ndarray, anchor_sigma: float) -> gtsam.PriorFactorPose2:
    """A prior on pose ``key`` at ``pose`` ``(3,)`` [m, m, rad] with world-frame covariance
    ``cov_world`` ``(3, 3)``, converted to GTSAM's body-frame tangent, plus ``anchor_sigma²``
    [m², rad²] on its diagonal: with a zero ``cov_world`` that tight prior fixes the gauge."""
    pose = np.asarray(pose, dtype=float)
    cov = pose_cov_world_to_body(pose[2], cov_world) + anchor_sigma**2 * np.eye(3)
    return gtsam.PriorFactorPose2(key, to_pose2(pose), gaussian(cov, regularisation=0.0))


def odometry_factor(key_from: int, key_to: int, delta: np.ndarray, cov: np.ndarray) -> gtsam.BetweenFactorPose2:
    """The relative motion ``delta`` ``(3,)`` (``key_from``'s frame) of one step, with its
    tangent covariance ``cov`` ``(3, 3)`` (``MotionModel.relative_motion``), regularised."""
    return gtsam.BetweenFactorPose2(key_from, key_to, to_pose2(delta), gaussian(cov))


def measurement_noise(sensor, count: int = 1) -> gtsam.noiseModel.Base:
    """Noise model of ``count`` stacked detections (``2 count`` rows), each with the sensor's
    full ``R``: ``[range, bearing]`` reordered to GTSAM's ``[bearing, range]`` for a
    range-bearing sensor, ``[x, y]`` for a Cartesian one."""
    R = np.asarray(sensor.R, dtype=float)
    if not isinstance(sensor, CartesianSensor):
        R = R[::-1, ::-1]
    return gaussian(np.kron(np.eye(count), R), regularisation=0.0)


def detection_factors(
    sensor, pose_keys: Sequence[int], landmark_keys: Sequence[int], z: np.ndarray
) -> list[gtsam.NonlinearFactor]:
    """Factors of detections ``z`` ``(n, 2)``: detection ``i`` of landmark ``landmark_keys[i]``
    from pose ``pose_keys[i]``; ``z`` holds ``[range, bearing]`` [m, rad], or ``[x, y]`` [m] in
    the robot frame for a :class:`~submap_slam.models.CartesianSensor`.

    Range-bearing: one ``BearingRangeFactor2D`` per detection. Cartesian: one
    :func:`cartesian_factor` for all ``n`` (none when ``n`` is 0), as GTSAM's Python wrapper has
    no built-in pose-to-point factor and each Python factor costs a call per linearisation.
    """
    z = np.asarray(z, dtype=float).reshape(-1, 2)
    if len(z) == 0:
        return []
    if isinstance(sensor, CartesianSensor):
        return [cartesian_factor(pose_keys, landmark_keys, z, measurement_noise(sensor, len(z)))]
    noise = measurement_noise(sensor)
    return [
        gtsam.BearingRangeFactor2D(int(p), int(l), gtsam.Rot2.fromAngle(b), r, noise)
        for p, l, (r, b) in zip(pose_keys, landmark_keys, z.tolist())
    ]


def cartesian_factor(
    pose_keys: Sequence[int], landmark_keys: Sequence[int], z: np.ndarray, noise: gtsam.noiseModel.Base
) -> gtsam.CustomFactor:
    """One ``CustomFactor`` for Cartesian detections ``z`` ``(m, 2)`` taken from one or more poses.

    Detection ``i`` sees landmark ``landmark_keys[i]`` from pose ``pose_keys[i]``; its error is
    ``R(θ)ᵀ (l − p) − z_i`` (the point in the robot frame), stacked into ``2m`` rows; ``noise``
    is ``2m``-dimensional. The factor's keys are the distinct poses, then the distinct landmarks.
    Jacobians are in GTSAM's local coordinates (a pose perturbed on the right by ``ξ = [v, ω]``).
    """
    z_flat = np.asarray(z, dtype=float).reshape(-1)
    m = len(z_flat) // 2
    poses, pose_row = np.unique(np.asarray(pose_keys, dtype=np.int64), return_inverse=True)
    landmarks, lm_row = np.unique(np.asarray(landmark_keys, dtype=np.int64), return_inverse=True)
    keys = [int(k) for k in poses] + [int(k) for k in landmarks]
    n_p = len(poses)
    # the stacked Jacobian (2m, 3 n_p + 2 n_l): rows 2i, 2i+1 of detection i; ∂q/∂ξ = [-I, (q_y, -q_x)ᵀ]
    # for a pose perturbed on the right by ξ = [v, ω], ∂q/∂l = R(θ)ᵀ
    x_row, y_row = 2 * np.arange(m), 2 * np.arange(m) + 1
    cp, cl = 3 * pose_row, 3 * n_p + 2 * lm_row
    template = np.zeros((2 * m, 3 * n_p + 2 * len(landmarks)))
    template[x_row, cp] = template[y_row, cp + 1] = -1.0
    varying = np.ravel_multi_index(
        (np.concatenate([x_row, y_row, x_row, x_row, y_row, y_row]), np.concatenate([cp + 2, cp + 2, cl, cl + 1, cl, cl + 1])),
        template.shape,
    )
    columns = [(3 * j, 3 * j + 3) for j in range(n_p)] + [(3 * n_p + 2 * j, 3 * n_p + 2 * j + 2) for j in range(len(landmarks))]

    def error(factor, values, H):
        P = np.array([[(q := values.atPose2(k)).x(), q.y(), q.theta()] for k in keys[:n_p]])[pose_row]
        L = np.array([values.atPoint2(k) for k in keys[n_p:]])[lm_row]
        c, s = np.cos(P[:, 2]), np.sin(P[:, 2])
        d = L - P[:, :2]
        q = np.empty((m, 2))
        q[:, 0] = c * d[:, 0] + s * d[:, 1]
        q[:, 1] = -s * d[:, 0] + c * d[:, 1]
        if H is not None:
            J = template.copy()
            J.flat[varying] = np.concatenate([q[:, 1], -q[:, 0], c, s, -s, c])
            for j, (a, b) in enumerate(columns):
                H[j] = J[:, a:b]
        return q.reshape(-1) - z_flat

    return gtsam.CustomFactor(noise, keys, error)


def cartesian_bearing_range_factors(
    sensor: CartesianSensor, pose_keys: Sequence[int], landmark_keys: Sequence[int], z: np.ndarray
) -> list[gtsam.NonlinearFactor]:
    """Cartesian detections ``z`` ``(n, 2)`` ([x, y] m, robot frame) as one built-in
    ``BearingRangeFactor2D`` each: bearing ``atan2(y, x)``, range ``hypot(x, y)``, noise
    ``J R Jᵀ`` with ``J = ∂(bearing, range)/∂(x, y) = [[−y/r², x/r²], [x/r, y/r]]`` at the
    measurement (for an isotropic ``R = σ² I``: σ_bearing = σ/r rad, σ_range = σ m, uncorrelated).

    This is the Cartesian likelihood to first order around the measurement, not the same
    objective: its optimum differs from the exact one of :func:`cartesian_factor` by a fraction
    of the sensor noise, most where detections are close (σ/r large). Victoria Park (σ = 0.63 m,
    ``benchmarks/isam2_reference.py``): poses up to 0.46 m (RMS 0.10 m) from the exact optimum.
    Detections closer than :data:`MIN_BEARING_RANGE` keep the exact factor (one
    :func:`cartesian_factor` for all of them).
    """
    z = np.asarray(z, dtype=float).reshape(-1, 2)
    x, y = z[:, 0], z[:, 1]
    r = np.hypot(x, y)
    far = r >= MIN_BEARING_RANGE
    R = np.asarray(sensor.R, dtype=float)
    factors: list[gtsam.NonlinearFactor] = []
    near = np.flatnonzero(~far)
    if len(near):
        factors.append(cartesian_factor([pose_keys[i] for i in near], [landmark_keys[i] for i in near], z[near],
                                        measurement_noise(sensor, len(near))))
    idx = np.flatnonzero(far)
    J = np.empty((len(idx), 2, 2))
    r2 = r[idx] ** 2
    J[:, 0, 0], J[:, 0, 1] = -y[idx] / r2, x[idx] / r2
    J[:, 1, 0], J[:, 1, 1] = x[idx] / r[idx], y[idx] / r[idx]
    covs = J @ R @ np.swapaxes(J, 1, 2)
    isotropic = R[0, 1] == 0.0 and R[0, 0] == R[1, 1]
    bearings = np.arctan2(y[idx], x[idx])
    for n, i in enumerate(idx.tolist()):
        noise = (gtsam.noiseModel.Diagonal.Sigmas(np.sqrt(np.diag(covs[n]))) if isotropic
                 else gaussian(covs[n], regularisation=0.0))
        factors.append(gtsam.BearingRangeFactor2D(int(pose_keys[i]), int(landmark_keys[i]),
                                                  gtsam.Rot2.fromAngle(float(bearings[n])), float(r[i]), noise))
    return factors


def cartesian_delta_factors(
    sensor: CartesianSensor, pose_keys: Sequence[int], landmark_keys: Sequence[int], z: np.ndarray
) -> list[gtsam.NonlinearFactor]:
    """Cartesian detections ``z`` ``(n, 2)`` ([x, y] m, robot frame) as one compiled
    ``gtsam_unstable.DeltaFactor`` each: error ``R(θ)ᵀ (l − p) − z_i`` (``Pose2.transformTo``),
    noise the sensor's ``R`` — the objective of :func:`cartesian_factor`, without Python calls."""
    noise = measurement_noise(sensor)
    return [gtsam_unstable.DeltaFactor(int(p), int(lm), zi, noise)
            for p, lm, zi in zip(pose_keys, landmark_keys, np.asarray(z, dtype=float).reshape(-1, 2))]


CARTESIAN_MODELS = {"delta": cartesian_delta_factors, "bearing_range": cartesian_bearing_range_factors}
"""How :func:`cartesian_detection_factors` writes Cartesian detections: ``"delta"`` exact and
compiled, ``"bearing_range"`` built-in with first-order noise. (``"python"``, the grouped
:func:`cartesian_factor`, is built by callers that group scans, e.g. :mod:`.batch`.)"""


def cartesian_detection_factors(
    model: str, sensor: CartesianSensor, pose_keys: Sequence[int], landmark_keys: Sequence[int], z: np.ndarray
) -> list[gtsam.NonlinearFactor]:
    """Factors of Cartesian detections in one of the :data:`CARTESIAN_MODELS`.

    Raises:
        ValueError: an unknown model.
    """
    if model not in CARTESIAN_MODELS:
        raise ValueError(f"unknown Cartesian factor model {model!r}; choose one of: {', '.join(CARTESIAN_MODELS)}")
    return CARTESIAN_MODELS[model](sensor, pose_keys, landmark_keys, z)
