"""Smoothing the robot path and map inside one submap, given what the rest of the graph knows.

The local EKF gives filtered poses: early poses of a submap never see its later detections.
After the global solve each submap's path is re-solved as a small batch problem: its odometry
and detection factors, plus a Gaussian prior on ``(B_i, B_{i+1}, its landmarks)`` that carries
the information of **all other** submaps. That prior is the global joint marginal information
on those variables minus the information of the submap's own factor,
``Λ_others = Λ_joint − Λ_i`` (exact for the linearised problem, as the submap factor is the only
term of the full Hessian that the local data contributes to those variables), so nothing is
counted twice and the covariances of the smoothed poses and landmarks are the global marginals
of the full problem, to first order. The cost is that of the submap alone.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from itertools import pairwise

import gtsam
import numpy as np
from scipy.linalg import cho_factor, cho_solve

from ..models import CartesianSensor
from .conversions import REGULARISATION, from_pose2, landmark_key, pose_cov_body_to_world, pose_key
from .covariance import factor_joint_covariances, key_dim
from .slam_factors import CARTESIAN_GROUP_SIZE, detection_factors

DENSE_LIMIT = 600
"""Unknowns of a submap problem up to which its pose covariances come from the dense inverse."""

__all__ = ["local_coordinates_prior", "smooth_submap", "SmoothedSubmap", "refine_submap", "RefinedSubmap"]


@dataclass(frozen=True)
class SmoothedSubmap:
    """One submap re-solved with the rest of the graph as a prior (world frame).

    Attributes:
        poses: ``(k + 1, 3)`` the path ``(x, y, θ)`` [m, m, rad].
        pose_covs: ``(k + 1, 3, 3)`` their marginal covariances.
        landmark_ids: ``(n,)`` global ids of the landmarks the submap observed.
        landmarks: ``(n, 2)`` their positions [m].
        landmark_covs: ``(n, 2, 2)`` their marginal covariances.
    """

    poses: np.ndarray
    pose_covs: np.ndarray
    landmark_ids: np.ndarray
    landmarks: np.ndarray
    landmark_covs: np.ndarray


def local_coordinates_prior(keys: Sequence[int], mean: gtsam.Values, information: np.ndarray) -> gtsam.CustomFactor:
    """A Gaussian prior ``½ δᵀ Λ δ`` on ``keys`` in GTSAM's local coordinates around ``mean``
    (``δ = x̂.localCoordinates(x)`` for a pose, ``x − x̂`` for a point). Λ is clipped to PSD."""
    eigval, eigvec = np.linalg.eigh(0.5 * (information + information.T))
    U = np.sqrt(np.clip(eigval, 0.0, None))[:, None] * eigvec.T  # Λ ≈ UᵀU
    keys = list(keys)
    poses = {k: mean.atPose2(k) for k in keys if _is_pose(mean, k)}
    points = {k: mean.atPoint2(k) for k in keys if k not in poses}
    dims = [3 if k in poses else 2 for k in keys]
    cols = np.cumsum([0, *dims])

    def error(this, values, jacobians):
        delta = np.concatenate(
            [poses[k].localCoordinates(values.atPose2(k)) if k in poses else values.atPoint2(k) - points[k] for k in keys]
        )
        if jacobians is not None:
            for n in range(len(keys)):
                jacobians[n] = U[:, cols[n] : cols[n + 1]]
        return U @ delta

    return gtsam.CustomFactor(gtsam.noiseModel.Unit.Create(len(U)), keys, error)


def _is_pose(values: gtsam.Values, key: int) -> bool:
    return gtsam.Symbol(key).chr() in (ord("b"), ord("x"))


def _submap_problem(first_pose, start_poses, steps, detections, sensor, landmarks) -> tuple[gtsam.NonlinearFactorGraph, gtsam.Values]:
    """The odometry and detection factors of one submap (arguments as in :func:`smooth_submap`;
    the factors of :mod:`~submap_slam.fusion.slam_factors`, as in the batch solver: a Cartesian
    factor per :data:`~submap_slam.fusion.slam_factors.CARTESIAN_GROUP_SIZE` detections of
    consecutive scans; range-bearing factors, one per detection, built in one call so that they
    share one noise model), and the initial values of its poses and landmarks.

    The keys are computed as arrays (``pose_key(k)`` is ``pose_key(0) + k``, likewise for
    landmarks) and the step covariances regularised in one operation: the same factors, in the
    same order, as one call per step and detection would build, in about 40 % less time."""
    graph = gtsam.NonlinearFactorGraph()
    values = gtsam.Values()
    x0, l0 = pose_key(0) + first_pose, landmark_key(0)
    for t, pose in enumerate(np.asarray(start_poses, dtype=float).tolist()):
        values.insert(x0 + t, gtsam.Pose2(*pose))
    for g, xy in landmarks.items():
        values.insert(l0 + g, np.asarray(xy, dtype=float))
    if steps:
        deltas = np.array([delta for delta, _ in steps], dtype=float).tolist()
        covs = np.array([cov for _, cov in steps], dtype=float)
        covs = 0.5 * (covs + covs.transpose(0, 2, 1)) + REGULARISATION * np.eye(3)  # gaussian(cov), all at once
        for t, (delta, cov) in enumerate(zip(deltas, covs)):
            graph.add(gtsam.BetweenFactorPose2(x0 + t, x0 + t + 1, gtsam.Pose2(*delta),
                                               gtsam.noiseModel.Gaussian.Covariance(cov)))
    if not detections:
        return graph, values
    counts = np.array([len(gids) for _, _, gids in detections])
    pose_keys = (x0 + np.repeat([t for t, _, _ in detections], counts)).tolist()
    landmark_keys = (l0 + np.concatenate([gids for _, _, gids in detections]).astype(np.int64)).tolist()
    z = np.concatenate([np.asarray(z, dtype=float).reshape(-1, 2) for _, z, _ in detections])
    if isinstance(sensor, CartesianSensor):  # whole scans, until a group reaches the size
        bounds, size = [0], 0
        for n, count in enumerate(counts.tolist()):
            size += count
            if size and (size >= CARTESIAN_GROUP_SIZE or n == len(counts) - 1):
                bounds.append(bounds[-1] + size)
                size = 0
    else:
        bounds = [0, len(z)]
    for a, b in pairwise(bounds):
        for factor in detection_factors(sensor, pose_keys[a:b], landmark_keys[a:b], z[a:b]):
            graph.add(factor)
    return graph, values


@dataclass(frozen=True)
class RefinedSubmap:
    """A submap's own data solved in batch, in its base frame (pose 0 fixed at the origin).

    Attributes:
        state: ``(3 + 2m,)`` ``[end pose; landmark 1; …; landmark m]``, like the EKF's state.
        cov: ``(3 + 2m, 3 + 2m)`` its joint covariance, in the EKF's coordinates (``x, y, θ``
            and landmark ``x, y``, all in the base frame).
        poses: ``(k + 1, 3)`` the local path.
        pose_covs: ``(k + 1, 3, 3)`` its marginal covariances (base frame), or ``None`` when
            not asked for.
    """

    state: np.ndarray
    cov: np.ndarray
    poses: np.ndarray
    pose_covs: np.ndarray | None


def refine_submap(
    steps: Sequence[tuple[np.ndarray, np.ndarray]],
    detections: Sequence[tuple[int, np.ndarray, np.ndarray]],
    sensor,
    poses: np.ndarray,
    labels: np.ndarray,
    landmarks: np.ndarray,
    pose_covariances: bool = True,
) -> RefinedSubmap:
    """Solve a closed submap's own odometry and detections as a batch problem from its filtered
    estimate: the EKF linearises each step once at the filtered state, the batch solution
    relinearises everything at the optimum of the submap's own data.

    Args:
        steps: ``k`` pairs ``(δ (3,), Σ_tangent (3, 3))`` of relative motion.
        detections: ``(local pose index, z (n, 2), labels (n,))``; every label in ``labels``.
        poses: ``(k + 1, 3)`` the filtered local path (pose 0 at the origin), initial guess.
        labels: ``(m,)`` the submap's landmark labels, order of the returned state.
        landmarks: ``(m, 2)`` their filtered positions, initial guess.
        pose_covariances: compute the path's marginal covariances (most of the cost of a long
            submap); ``False``: :attr:`RefinedSubmap.pose_covs` is ``None``.

    Raises:
        RuntimeError: the problem is ill-posed (GTSAM's indeterminant linear system).
    """
    k = len(steps)
    graph, values = _submap_problem(0, poses, steps, detections, sensor, dict(zip(labels.tolist(), landmarks)))
    graph.add(gtsam.PriorFactorPose2(pose_key(0), gtsam.Pose2(), gtsam.noiseModel.Isotropic.Sigma(3, 1e-9)))
    solution = gtsam.LevenbergMarquardtOptimizer(graph, values).optimize()
    pose_keys = [pose_key(t) for t in range(k + 1)]
    keys = [pose_key(k), *(landmark_key(g) for g in labels.tolist())]
    path = np.array([from_pose2(solution.atPose2(key)) for key in pose_keys])
    path[0] = 0.0  # held there by a 1e-9 prior: the base by definition
    state = np.concatenate([path[-1], *(solution.atPoint2(key) for key in keys[1:])])
    J = np.eye(len(state))  # GTSAM tangent (body frame) → the EKF's (x, y, θ) of the end pose
    c, s = np.cos(path[-1, 2]), np.sin(path[-1, 2])
    J[:2, :2] = [[c, -s], [s, c]]
    cov = J @ _joint_covariance(graph, solution, keys) @ J.T
    world_covs = None
    if pose_covariances:
        body_covs, _ = _marginal_covariances(graph, solution, pose_keys, [])
        world_covs = np.array([pose_cov_body_to_world(p[2], c) for p, c in zip(path, body_covs)])
        world_covs[0] = 0.0
    return RefinedSubmap(state, 0.5 * (cov + cov.T), path, world_covs)


def _joint_covariance(graph: gtsam.NonlinearFactorGraph, solution: gtsam.Values, keys: list[int]) -> np.ndarray:
    """Joint covariance of ``keys`` (GTSAM tangent coordinates): dense inverse of a small problem
    (up to :data:`DENSE_LIMIT` unknowns), one GTSAM joint-marginal query otherwise."""
    if sum(key_dim(key) for key in solution.keys()) > DENSE_LIMIT:
        return gtsam.Marginals(graph, solution).jointMarginalCovariance(gtsam.KeyVector(keys)).fullMatrix()
    return _dense_covariance(graph, solution, keys)


def _dense_covariance(graph: gtsam.NonlinearFactorGraph, solution: gtsam.Values, keys: list[int]) -> np.ndarray:
    """Joint covariance of ``keys`` from the Cholesky factor of the problem's dense information
    matrix (its columns for ``keys`` only).

    Raises:
        RuntimeError: the information matrix is not positive definite.
    """
    known = set(keys)
    ordering = gtsam.Ordering()
    for key in [*keys, *(key for key in solution.keys() if key not in known)]:
        ordering.push_back(key)
    information, _ = graph.linearize(solution).hessian(ordering)
    n = sum(key_dim(key) for key in keys)
    try:
        return cho_solve(cho_factor(information), np.eye(len(information))[:, :n])[:n]
    except np.linalg.LinAlgError as e:
        raise RuntimeError(f"the submap's information matrix is not positive definite ({e})") from e


def smooth_submap(
    first_pose: int,
    start_poses_w: np.ndarray,
    steps: Sequence[tuple[np.ndarray, np.ndarray]],
    detections: Sequence[tuple[int, np.ndarray, np.ndarray]],
    sensor,
    landmarks_w: dict[int, np.ndarray],
    prior_keys: Sequence[int],
    prior_mean: gtsam.Values,
    prior_information: np.ndarray,
) -> SmoothedSubmap:
    """The smoothed path and landmarks of one submap in the world frame, with their covariances.

    The mean is the submap's data solved with the prior's variables held at ``prior_mean``: the
    path *conditioned* on the global estimate of the bases and landmarks, so it joins its
    neighbours' paths. Solving it under the marginal prior instead lets each submap move on its
    own along the map's weakly constrained directions (a rotation about the start of a long
    run): on I-SLSJF 8240 every submap moved rigidly by 0.1–3 m and the ATE went from 0.27 m
    to 0.65–0.79 m. The covariances are the marginals: the same factors with the prior
    ``Λ_others`` on those variables, linearised at the conditional path.

    Args:
        first_pose: index in the whole run of the submap's pose 0.
        start_poses_w: ``(k + 1, 3)`` initial guess (the base composed with the local path).
        steps: ``k`` pairs ``(δ (3,), Σ_tangent (3, 3))`` of relative motion.
        detections: ``(local pose index, z (n, 2), global landmark ids (n,))``.
        landmarks_w: initial guess of every landmark seen, by global id.
        prior_keys: keys of the prior — the submap's two bases (as ``base_key``s), then any
            landmarks (``joint`` fusion).
        prior_mean: their global estimates (bases under ``base_key``).
        prior_information: ``Λ_others`` in the order of ``prior_keys``.

    Returns:
        The :class:`SmoothedSubmap`: its landmarks are those of ``detections`` (those in the
        prior stay at ``prior_mean``).
    """
    k = len(steps)
    graph, values = _submap_problem(first_pose, start_poses_w, steps, detections, sensor, landmarks_w)
    rename = {prior_keys[0]: pose_key(first_pose), prior_keys[1]: pose_key(first_pose + k)}
    keys = [rename.get(key, key) for key in prior_keys]
    held = gtsam.NonlinearFactorGraph(graph)
    mean = gtsam.Values()
    stiff = {3: gtsam.noiseModel.Isotropic.Sigma(3, 1e-6), 2: gtsam.noiseModel.Isotropic.Sigma(2, 1e-6)}
    for old, new in zip(prior_keys, keys):
        if old in rename:
            mean.insert(new, prior_mean.atPose2(old))
            held.add(gtsam.PriorFactorPose2(new, prior_mean.atPose2(old), stiff[3]))
        else:
            mean.insert(new, prior_mean.atPoint2(old))
            held.add(gtsam.PriorFactorPoint2(new, prior_mean.atPoint2(old), stiff[2]))
    solution = gtsam.LevenbergMarquardtOptimizer(held, values).optimize()
    graph.add(local_coordinates_prior(keys, mean, prior_information))
    pose_keys = [pose_key(first_pose + t) for t in range(k + 1)]
    ids = np.unique(np.concatenate([gids for _, _, gids in detections])) if detections else np.zeros(0, np.int64)
    pose_covs, landmark_covs = _marginal_covariances(graph, solution, pose_keys, [landmark_key(g) for g in ids.tolist()])
    poses = np.array([from_pose2(solution.atPose2(key)) for key in pose_keys])
    world_covs = np.array([pose_cov_body_to_world(p[2], cov) for p, cov in zip(poses, pose_covs)])
    xy = np.array([solution.atPoint2(landmark_key(g)) for g in ids.tolist()]).reshape(-1, 2)
    return SmoothedSubmap(poses, world_covs, ids.astype(np.int64), xy, landmark_covs)


def _marginal_covariances(
    graph: gtsam.NonlinearFactorGraph, solution: gtsam.Values, pose_keys: list[int], landmark_keys: list[int]
) -> tuple[np.ndarray, np.ndarray]:
    """Marginal covariances ``(k, 3, 3)`` of ``pose_keys`` (GTSAM tangent, body frame) and
    ``(n, 2, 2)`` of ``landmark_keys`` (world frame).

    A small submap problem (up to :data:`DENSE_LIMIT` unknowns) has its dense information matrix
    inverted: faster than a Bayes-tree query per variable. A long one (Victoria Park: ~1100 poses
    per submap) would make that cubic, so there the marginals come from one pass over its Bayes
    tree (:func:`~submap_slam.fusion.covariance.factor_joint_covariances`).
    """
    wanted = [*pose_keys, *landmark_keys]
    k, n = len(pose_keys), len(landmark_keys)
    if sum(key_dim(key) for key in solution.keys()) > DENSE_LIMIT:
        blocks = factor_joint_covariances(graph, solution, [[key] for key in wanted])
        return np.array(blocks[:k]).reshape(-1, 3, 3), np.array(blocks[k:]).reshape(-1, 2, 2)
    cov = _dense_covariance(graph, solution, wanted)
    n_pose = 3 * k
    pose_blocks = cov[:n_pose, :n_pose].reshape(k, 3, k, 3)[np.arange(k), :, np.arange(k), :]
    landmark_blocks = cov[n_pose:, n_pose:].reshape(n, 2, n, 2)[np.arange(n), :, np.arange(n), :]
    return pose_blocks, landmark_blocks
