"""The global graph of multi-robot submap SLAM: every robot's submaps in one factor graph.

Variables: robot ``r``'s submap bases ``B_{r,i}`` (:func:`robot_base_key`) and the global
landmarks ``L_g`` (:func:`~.conversions.landmark_key`). Factors: one
:func:`~.factors.submap_factor` per closed submap (``joint`` submap joining, as in
:class:`~.strategies.JointFusion`), a prior on the first robot's first base (the world frame),
landmark equality factors, and :func:`robot_detection_factor` — robot ``o`` measured range and
bearing to robot ``t`` at one time. The robots' poses at that time are their submaps' local
poses ``p_o``, ``p_t`` (fixed, in their base frames) composed with the bases:

    P_o = B_o ⊕ p_o,   d = R(φ_o)ᵀ (t(B_t ⊕ p_t) − t(P_o)),   h = [|d|, atan2(d_y, d_x)],

``e = h − z`` (bearing wrapped). Its noise is the sensor's ``R`` plus the local poses'
covariances carried through ``h`` (first order, at the factor's creation; the local poses'
correlation with their submap factors is ignored). Jacobians are with respect to GTSAM's right
perturbation of each base (to first order ``t + R ξ_xy``, ``θ + ξ_θ``, as in
``submap_slam/fusion/factors.py``). With ``S = [[0, −1], [1, 0]]`` and ``D = ∂h/∂d =
[[d_x, d_y]/r; [−d_y, d_x]/r²]``:

    ∂d/∂t(P_o) = −R(φ_o)ᵀ,  ∂d/∂φ_o = −S d,  ∂d/∂t(P_t) = R(φ_o)ᵀ,
    ∂P_o/∂ξ_o = [[R_o, R_o S p_o,xy], [0, 0, 1]],  ∂t(P_t)/∂ξ_t = [R_t, R_t S p_t,xy].

Numpy in and out; this module does not import the estimators.
"""

from __future__ import annotations

from collections.abc import Sequence

import gtsam
import numpy as np

from ..geometry import compose, transform_points, wrap_angle
from .conversions import gaussian, landmark_key, pose_cov_body_to_world, to_pose2, from_pose2
from .factors import landmark_equality_factor, submap_factor
from .graph import IncrementalGraph
from .slam_factors import detection_factors, odometry_factor, pose_prior_factor

__all__ = ["robot_base_key", "robot_detection_error", "robot_detection_noise", "robot_detection_factor",
           "MultiRobotGraph", "ROBOT_STRIDE", "multirobot_pose_key", "batch_multirobot"]

ROBOT_STRIDE = 10_000_000
"""Submap indices of one robot stay below this (key index ``robot·ROBOT_STRIDE + i``)."""

ANCHOR_SIGMA = 1e-6
"""m and rad: the prior on the first robot's first base (the world frame's gauge)."""

EQUALITY_SIGMA = 1e-3
"""m: equality factor between two landmark variables found to be one object."""

_S = np.array([[0.0, -1.0], [1.0, 0.0]])


def robot_base_key(robot: int, i: int) -> int:
    """Key of robot ``robot``'s submap base ``i``: a base symbol (``b``, which
    ``submap_slam/fusion/covariance.py`` knows as a pose) of index ``robot·ROBOT_STRIDE + i``."""
    return gtsam.symbol("b", robot * ROBOT_STRIDE + i)


def _rot(theta: float) -> np.ndarray:
    c, s = np.cos(theta), np.sin(theta)
    return np.array([[c, -s], [s, c]])


def robot_detection_error(base_o: np.ndarray, base_t: np.ndarray, p_o: np.ndarray, p_t: np.ndarray, z: np.ndarray,
                          want_jacobians: bool = False):
    """Error ``h − z`` ``(2,)`` of a robot-to-robot detection (see the module docstring).

    Args:
        base_o, base_t: ``(3,)`` the observer's and the target's bases, world frame.
        p_o, p_t: ``(3,)`` their poses at the detection, each in its own base's frame.
        z: ``(2,)`` measured ``[range m, bearing rad]``.

    Returns:
        ``error`` or ``(error, J_o (2, 3), J_t (2, 3), L_o (2, 3), L_t (2, 3))``: Jacobians with
        respect to the bases' right perturbations and to ``p_o``, ``p_t`` (additive, base frames).
    """
    Po = compose(base_o, p_o)
    pt = transform_points(base_t, np.asarray(p_t, float)[None, :2])[0]
    Rt = _rot(Po[2]).T
    d = Rt @ (pt - Po[:2])
    r = float(np.hypot(d[0], d[1]))
    error = np.array([r - z[0], wrap_angle(np.arctan2(d[1], d[0]) - z[1])])
    if not want_jacobians:
        return error
    D = np.array([[d[0] / r, d[1] / r], [-d[1] / r**2, d[0] / r**2]])
    J_Po = D @ np.column_stack([-Rt, [d[1], -d[0]]])  # (2, 3) world x, y, φ of P_o
    J_Pt = D @ Rt  # (2, 2) world x, y of the target
    R_o, R_t = _rot(base_o[2]), _rot(base_t[2])
    A_o = np.zeros((3, 3))
    A_o[:2, :2], A_o[:2, 2], A_o[2, 2] = R_o, R_o @ _S @ p_o[:2], 1.0
    A_t = np.column_stack([R_t, R_t @ _S @ p_t[:2]])
    L_o = J_Po @ np.block([[R_o, np.zeros((2, 1))], [np.zeros((1, 2)), np.ones((1, 1))]])
    L_t = np.column_stack([J_Pt @ R_t, np.zeros(2)])
    return error, J_Po @ A_o, J_Pt @ A_t, L_o, L_t


def robot_detection_noise(base_o, base_t, p_o, cov_o, p_t, cov_t, sensor_R) -> np.ndarray:
    """``(2, 2)`` noise of the factor: ``R + L_o Σ_o L_oᵀ + L_t Σ_t L_tᵀ`` at the given estimate
    (``cov_o``, ``cov_t``: ``(3, 3)`` covariances of the local poses in their base frames)."""
    z0 = np.zeros(2)
    _, _, _, L_o, L_t = robot_detection_error(base_o, base_t, p_o, p_t, z0, want_jacobians=True)
    return np.asarray(sensor_R, float) + L_o @ cov_o @ L_o.T + L_t @ cov_t @ L_t.T


def robot_detection_factor(key_o: int, key_t: int, p_o: np.ndarray, p_t: np.ndarray, z: np.ndarray,
                           cov: np.ndarray) -> gtsam.CustomFactor:
    """The factor of one robot-to-robot detection over ``(B_o, B_t)`` (noise covariance ``cov`` ``(2, 2)``)."""
    p_o, p_t, z = (np.asarray(v, dtype=float).copy() for v in (p_o, p_t, z))

    def error(this: gtsam.CustomFactor, values: gtsam.Values, jacobians) -> np.ndarray:
        keys = this.keys()
        bo, bt = from_pose2(values.atPose2(keys[0])), from_pose2(values.atPose2(keys[1]))
        if jacobians is None:
            return robot_detection_error(bo, bt, p_o, p_t, z)
        e, J_o, J_t, _, _ = robot_detection_error(bo, bt, p_o, p_t, z, want_jacobians=True)
        jacobians[0], jacobians[1] = J_o, J_t
        return e

    return gtsam.CustomFactor(gaussian(cov, 0.0), [key_o, key_t], error)


class MultiRobotGraph:
    """Every anchored robot's submaps, the robot-to-robot detections and the landmark merges.

    Args:
        start: ``(3,)`` the first robot's start (world frame), where ``B_{0,0}`` is held.
        start_cov: ``(3, 3)`` its covariance (zeros: the world frame is anchored there).
        solver: ``"isam2"`` or ``"lm"`` (:class:`~.graph.IncrementalGraph`).
    """

    def __init__(self, start: np.ndarray, start_cov: np.ndarray, solver: str = "isam2"):
        self.graph = IncrementalGraph(solver)
        self.graph.add(pose_prior_factor(robot_base_key(0, 0), np.asarray(start, float), np.asarray(start_cov, float),
                                         ANCHOR_SIGMA))
        self.graph.insert(robot_base_key(0, 0), to_pose2(start))
        self.submaps: dict[int, int] = {0: 0}  # robot → submaps in the graph
        self.detections: list[tuple[int, int, int, int]] = []  # (observer, base i, target, base j)

    @property
    def warnings(self) -> list[str]:
        return self.graph.warnings

    def has_robot(self, robot: int) -> bool:
        return robot in self.submaps

    def add_robot(self, robot: int, first_base: np.ndarray) -> None:
        """Make room for robot ``robot``'s submaps, its first base guessed at ``first_base`` (world
        frame). It has no prior: what anchored it (shared landmarks, detections) must follow
        before the next :meth:`update`."""
        if robot in self.submaps:
            raise ValueError(f"robot {robot} is already in the graph")
        self.graph.insert(robot_base_key(robot, 0), to_pose2(first_base))
        self.submaps[robot] = 0

    def base(self, robot: int, i: int) -> np.ndarray:
        """``(3,)`` current estimate of ``B_{robot,i}``."""
        return from_pose2(self.graph.estimate.atPose2(robot_base_key(robot, i)))

    def landmark(self, g: int) -> np.ndarray | None:
        """``(2,)`` current estimate of ``L_g``, ``None`` if it is not a variable."""
        key = landmark_key(g)
        return np.asarray(self.graph.estimate.atPoint2(key)) if self.graph.exists(key) else None

    def add_submap(self, robot: int, state: np.ndarray, cov: np.ndarray, landmark_ids: np.ndarray) -> None:
        """Robot ``robot``'s next closed submap ``j`` (end pose and landmarks in base ``j``'s frame,
        ``(3 + 2m,)`` with covariance): a new base ``B_{robot,j+1}`` and its submap factor over the
        landmarks ``landmark_ids`` ``(m,)`` (new ones are inserted at the submap's estimate)."""
        j = self.submaps[robot]
        base = self.base(robot, j)
        self.graph.insert(robot_base_key(robot, j + 1), to_pose2(compose(base, state[:3])))
        ids = np.asarray(landmark_ids, dtype=np.int64).tolist()
        for g, xy in zip(ids, transform_points(base, state[3:].reshape(-1, 2))):
            if not self.graph.exists(landmark_key(g)):
                self.graph.insert(landmark_key(g), xy)
        self.graph.add(submap_factor(robot_base_key(robot, j), robot_base_key(robot, j + 1),
                                     [landmark_key(g) for g in ids], state, cov))
        self.submaps[robot] = j + 1

    def add_detection(self, observer: int, i: int, p_o: np.ndarray, cov_o: np.ndarray, target: int, j: int,
                      p_t: np.ndarray, cov_t: np.ndarray, z: np.ndarray, sensor_R: np.ndarray) -> None:
        """A robot-to-robot detection: ``observer`` at local pose ``p_o`` of its base ``i`` saw
        ``target`` at local pose ``p_t`` of its base ``j`` (covariances ``(3, 3)`` in the base frames)."""
        cov = robot_detection_noise(self.base(observer, i), self.base(target, j), p_o, cov_o, p_t, cov_t, sensor_R)
        self.graph.add(robot_detection_factor(robot_base_key(observer, i), robot_base_key(target, j), p_o, p_t, z, cov))
        self.detections.append((observer, i, target, j))

    def merge_landmarks(self, g_new: int, g_old: int) -> bool:
        """``L_new = L_old`` (a stiff equality factor) when both are variables."""
        a, b = landmark_key(g_old), landmark_key(g_new)
        if not (self.graph.exists(a) and self.graph.exists(b)) or a == b:
            return False
        self.graph.add(landmark_equality_factor(a, b, EQUALITY_SIGMA))
        return True

    def update(self) -> None:
        self.graph.update()

    def solve(self) -> dict[str, float]:
        """Levenberg–Marquardt over the whole graph."""
        return self.graph.optimize_batch()

    def chi_square(self) -> tuple[float, int]:
        return self.graph.chi_square()

    def base_covariances(self, bases: Sequence[tuple[int, int]]) -> list[np.ndarray] | None:
        """World-frame ``(3, 3)`` marginal covariance of each base ``(robot, i)``; ``None`` (a
        warning recorded) when the graph is too ill-conditioned."""
        joints = self.graph.joint_covariances([[robot_base_key(r, i)] for r, i in bases])
        if joints is None:
            return None
        return [pose_cov_body_to_world(self.base(r, i)[2], c) for (r, i), c in zip(bases, joints)]

    def landmark_covariances(self, ids: Sequence[int]) -> list[np.ndarray] | None:
        """``(2, 2)`` marginal covariance of each landmark variable ``L_g``; ``None`` when unavailable."""
        return self.graph.joint_covariances([[landmark_key(g)] for g in ids])


def multirobot_pose_key(robot: int, k: int) -> int:
    """Key of robot ``robot``'s pose ``k`` in :func:`batch_multirobot`."""
    return gtsam.symbol("x", robot * ROBOT_STRIDE + k)


def batch_multirobot(start: np.ndarray, start_cov: np.ndarray, guesses: Sequence[np.ndarray],
                     motions: Sequence[tuple[np.ndarray, np.ndarray]],
                     detections: Sequence[tuple[np.ndarray, np.ndarray, np.ndarray]], sensor,
                     robot_detections: Sequence[tuple[int, int, int, int, np.ndarray]], robot_R: np.ndarray,
                     max_iterations: int = 100) -> tuple[list[np.ndarray], dict[int, np.ndarray], dict[str, float]]:
    """The full multi-robot SLAM problem with landmark ids, solved by Levenberg–Marquardt.

    Every pose of every robot and every landmark is a variable: a prior on robot 0's pose 0
    (``start``, ``start_cov``), one odometry factor per step, one range-bearing factor per
    landmark detection (:func:`~.slam_factors.detection_factors`) and one
    robot-to-robot detection (:func:`robot_detection_factor` with zero local poses, as GTSAM's
    ``BearingRangeFactorPose2``: a Python factor costs a copy of all values per call, which on
    75 000 poses made each iteration minutes long; noise ``robot_R``). The other robots' starts
    have no prior.

    Args:
        guesses: per robot ``(K_r + 1, 3)`` initial poses, world frame (e.g. a multi-robot estimate).
        motions: per robot ``(deltas (K_r, 3), covs (K_r, 3, 3))`` relative motions and their
            tangent covariances (``MotionModel.relative_motion``).
        detections: per robot ``(pose index (n,), z (n, 2), landmark id (n,))``.
        sensor: the landmark sensor model.
        robot_detections: ``(observer, pose index, target, pose index, z (2,))``.

    Returns:
        ``(poses per robot, {landmark id: (2,)}, {"initial_error", "final_error", "iterations"})``.
    """

    graph = gtsam.NonlinearFactorGraph()
    values = gtsam.Values()
    graph.add(pose_prior_factor(multirobot_pose_key(0, 0), np.asarray(start, float), np.asarray(start_cov, float),
                                ANCHOR_SIGMA))
    landmarks: dict[int, np.ndarray] = {}
    for r, (guess, (deltas, covs), (index, z, ids)) in enumerate(zip(guesses, motions, detections)):
        for k, pose in enumerate(guess):
            values.insert(multirobot_pose_key(r, k), to_pose2(pose))
        for k, (delta, cov) in enumerate(zip(deltas, covs)):
            graph.add(odometry_factor(multirobot_pose_key(r, k), multirobot_pose_key(r, k + 1), delta, cov))
        index, z, ids = np.asarray(index, np.int64), np.asarray(z, float).reshape(-1, 2), np.asarray(ids, np.int64)
        for k, (rng, bearing), g in zip(index.tolist(), z.tolist(), ids.tolist()):
            if g not in landmarks:
                pose = guess[k]
                landmarks[g] = pose[:2] + rng * np.array([np.cos(pose[2] + bearing), np.sin(pose[2] + bearing)])
        for f in detection_factors(sensor, [multirobot_pose_key(r, k) for k in index.tolist()],
                                   [landmark_key(g) for g in ids.tolist()], z):
            graph.add(f)
    for g, xy in landmarks.items():
        values.insert(landmark_key(g), np.asarray(xy, float))
    noise = gaussian(np.asarray(robot_R, float)[::-1, ::-1], 0.0)  # GTSAM's order: bearing, range
    for o, k_o, t, k_t, z in robot_detections:  # robot_detection_factor with zero local poses, in C++
        graph.add(gtsam.BearingRangeFactorPose2(multirobot_pose_key(o, k_o), multirobot_pose_key(t, k_t),
                                                gtsam.Rot2(float(z[1])), float(z[0]), noise))
    params = gtsam.LevenbergMarquardtParams()
    params.setMaxIterations(max_iterations)
    params.setRelativeErrorTol(1e-8)
    optimizer = gtsam.LevenbergMarquardtOptimizer(graph, values, params)
    initial_error = graph.error(values)
    solution = optimizer.optimize()
    poses = [np.array([from_pose2(solution.atPose2(multirobot_pose_key(r, k))) for k in range(len(guess))])
             for r, guess in enumerate(guesses)]
    points = {g: np.asarray(solution.atPoint2(landmark_key(g))) for g in landmarks}
    return poses, points, {"initial_error": initial_error, "final_error": graph.error(solution),
                           "iterations": optimizer.iterations()}
