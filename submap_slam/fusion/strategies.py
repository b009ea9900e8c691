"""How closed submaps enter the global graph of submap SLAM: the fusion strategies.

The submap estimator (``submap_slam/estimators/submap/``) reaches the global factor graph only
through a :class:`FusionStrategy`, in numpy: poses ``(3,)`` ``[x, y, θ]`` [m, m, rad] and points
``(2,)`` [m] in the world frame unless a docstring names another, covariances in those same
coordinates. The graph's variables are the submap bases ``B_i`` (``base_key(i)``, ``B_0`` under a
prior at the start) and, for :class:`JointFusion`, the global landmarks ``L_g``
(``landmark_key(g)``, ``g`` a global landmark id given by the estimator's matching).

- :class:`JointFusion` (submap joining): one :func:`~.factors.submap_factor` per submap over
  ``(B_i, B_{i+1}, its landmarks)`` whose measurement is the submap's whole estimate with its
  full covariance; a landmark matched across submaps is one variable, so a loop closure needs
  no factor of its own, and two landmarks found to be one get a stiff equality factor. This
  reaches the full-batch optimum when linearisation is good.
- :class:`PoseGraphFusion` (ATLAS / Hierarchical SLAM): a relative-pose factor of each submap's
  end pose with its marginal covariance, and one per loop closure under a robust kernel; the
  landmarks stay in their submaps and the global map fuses their copies.

Strategies import nothing of ``submap_slam.estimators`` (which imports every method on import):
they take and return numpy arrays, and the estimator builds its ``LandmarkMap``.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass
from typing import ClassVar, Literal

import gtsam
import numpy as np

from ..geometry import compose, compose_jacobians, transform_points
from .conversions import base_key, from_pose2, key_index, landmark_key, pose_cov_body_to_world, to_pose2
from .factors import landmark_equality_factor, relative_pose_factor, submap_factor
from .graph import IncrementalGraph
from .slam_factors import pose_prior_factor
from .smoothing import SmoothedSubmap, smooth_submap

__all__ = ["FUSION_STRATEGIES", "FusionStrategy", "GlobalCovariances", "JointFusion", "PoseGraphFusion",
           "information_fusion", "make_fusion"]

ANCHOR_SIGMA = 1e-6
"""m and rad: standard deviation added to the prior on ``B_0`` (with a zero initial covariance,
the tight prior that fixes the gauge)."""

EQUALITY_SIGMA = 1e-3
"""m: standard deviation of the equality factor between two landmark variables found to be one."""

LandmarkArrays = tuple[np.ndarray, np.ndarray, np.ndarray]
"""A landmark map as arrays: global ids ``(M,)`` int, positions ``(M, 2)`` [m], covariances ``(M, 2, 2)`` [m²]."""


@dataclass(frozen=True)
class GlobalCovariances:
    """Marginal covariances of the global solution, world frame.

    Attributes:
        bases: base index → ``(3, 3)`` covariance of ``B_i`` (``[x, y, θ]``).
        landmarks: global id → ``(2, 2)`` covariance of ``L_g`` (empty when not available, and
            always for :class:`PoseGraphFusion`, which has no landmark variables).
        joints: per submap, the joint covariance of its factor's variables in GTSAM's tangent
            coordinates (poses body frame) and the factor's key order ``(B_i, B_{i+1}, L…)``;
            ``None`` when the covariances were not read off the graph.
    """

    bases: dict[int, np.ndarray]
    landmarks: dict[int, np.ndarray]
    joints: list[np.ndarray] | None = None

    def base_or_zero(self, i: int) -> np.ndarray:
        """``(3, 3)`` covariance of ``B_i``, zero when it is not finite."""
        cov = self.bases[i]
        return np.zeros((3, 3)) if np.isnan(cov).any() else cov


@dataclass(frozen=True)
class _Fused:
    """What a strategy keeps of one closed submap (its own base frame)."""

    factor: gtsam.NonlinearFactor
    global_ids: np.ndarray  # (m,) int
    landmarks: np.ndarray  # (m, 2) m
    landmark_covs: np.ndarray  # (m, 2, 2) m²


class FusionStrategy(ABC):
    """The global graph of submap SLAM and the factors closed submaps bring to it.

    Submaps are added in order (submap ``j`` ties ``B_j`` to the new ``B_{j+1}``). The global
    solve is incremental (``solver="isam2"``: only the new factors at each :meth:`update`) or
    batch (``"lm"``), as in :class:`~.graph.IncrementalGraph`.

    Args:
        initial_pose: ``(3,)`` the start, where ``B_0`` is.
        initial_cov: ``(3, 3)`` its world-frame covariance (zero: the world frame is anchored
            there; otherwise converted to GTSAM's body-frame tangent, as in the batch solver).
        solver: ``"isam2"`` or ``"lm"``.
        loop_kernel, kernel_threshold: robust kernel of loop-closure factors and its width in σ
            (:func:`~.conversions.robust`); used by strategies that add such factors.
        relinearize_threshold, relinearize_skip: iSAM2's relinearisation (see
            :class:`~.graph.IncrementalGraph`).
    """

    name: ClassVar[str]
    uses_loop_factors: ClassVar[bool]
    """Whether a loop closure enters the graph as a relative-pose factor between two bases
    (``True``), or only through the landmark variables the two submaps share (``False``): with
    known landmark ids, the estimator then computes no loop-closure transforms at all."""

    def __init__(self, initial_pose: np.ndarray, initial_cov: np.ndarray, solver: Literal["isam2", "lm"] = "isam2",
                 loop_kernel: str | None = None, kernel_threshold: float = 1.345,
                 relinearize_threshold: float = 0.1, relinearize_skip: int = 10):
        initial_pose = np.asarray(initial_pose, dtype=float)
        self._initial_cov = np.asarray(initial_cov, dtype=float)
        self._loop_noise = (loop_kernel, kernel_threshold)
        self.graph = IncrementalGraph(solver, relinearize_threshold, relinearize_skip)
        self.graph.add(pose_prior_factor(base_key(0), initial_pose, self._initial_cov, ANCHOR_SIGMA))
        self.graph.insert(base_key(0), to_pose2(initial_pose))
        self._submaps: list[_Fused] = []

    @property
    def warnings(self) -> list[str]:
        """What went wrong in the global solves (the estimator appends its own local failures)."""
        return self.graph.warnings

    def base(self, i: int) -> np.ndarray:
        """``(3,)`` the current estimate of ``B_i``."""
        return from_pose2(self.graph.pose(base_key(i)))

    # ------------------------------------------------------------------ building the graph
    def add_submap(self, state: np.ndarray, cov: np.ndarray, global_ids: np.ndarray, landmark_covs: np.ndarray) -> None:
        """Fuse the next closed submap ``j``: a new base ``B_{j+1} = B_j ⊕ x_end`` and its factor.

        Args:
            state: ``(3 + 2m,)`` ``[x_end; l_1; …; l_m]``, end pose and landmarks in base ``j``'s frame.
            cov: ``(3 + 2m, 3 + 2m)`` its joint covariance (same frame).
            global_ids: ``(m,)`` the global id of each landmark.
            landmark_covs: ``(m, 2, 2)`` the landmarks' marginal covariances (the diagonal blocks of ``cov``).
        """
        j = len(self._submaps)
        base = self.base(j)
        self.graph.insert(base_key(j + 1), to_pose2(compose(base, state[:3])))
        global_ids = np.asarray(global_ids, dtype=np.int64)
        landmarks = state[3:].reshape(-1, 2)
        factor = self._submap_factor(j, base, state, cov, global_ids, landmarks)
        self.graph.add(factor)
        self._submaps.append(_Fused(factor, global_ids, landmarks, landmark_covs))

    @abstractmethod
    def _submap_factor(self, j: int, base: np.ndarray, state: np.ndarray, cov: np.ndarray,
                       global_ids: np.ndarray, landmarks: np.ndarray) -> gtsam.NonlinearFactor:
        """The factor of submap ``j`` (adding any new variables it needs); ``base``: ``B_j``'s estimate."""

    def add_loop_closure(self, i: int, j: int, transform: np.ndarray, cov: np.ndarray) -> None:
        """Submap ``j``'s base is at ``transform`` ``(3,)`` in base ``i``'s frame, with covariance
        ``cov`` ``(3, 3)`` (that frame). Default: nothing (the shared landmarks carry it)."""

    @abstractmethod
    def merge_landmarks(self, g_new: int, g_old: int) -> bool:
        """Global landmarks ``g_new`` and ``g_old`` are one object. ``False``: it could not be
        expressed in the graph (the estimator then keeps them apart)."""

    def landmark_difference_covariances(self, pairs: np.ndarray) -> np.ndarray | None:
        """``(k, 2, 2)`` covariance of ``L_a − L_b`` for global landmark pairs ``(k, 2)`` at the
        current estimate, cross-covariance included; ``None`` when the strategy has no landmark
        variables or the graph cannot be factorised."""
        return None

    def move(self, correction: np.ndarray, bases: Iterable[int], landmark_ids: Iterable[int]) -> None:
        """Move a piece of map rigidly by ``correction`` ``(3,)`` (world frame, ``x ↦ correction ⊕ x``):
        the bases ``bases`` and whichever of the landmarks ``landmark_ids`` are variables. The move
        is a new initial guess, solved from at the next :meth:`update`."""
        moved = {base_key(b): to_pose2(compose(correction, self.base(b))) for b in bases}
        moved.update(self._moved_landmarks(correction, landmark_ids))
        self.graph.reset_estimate(moved)

    def _moved_landmarks(self, correction: np.ndarray, landmark_ids: Iterable[int]) -> dict[int, np.ndarray]:
        """New guesses ``{key: (2,)}`` of the landmark variables among ``landmark_ids``. Default: none."""
        return {}

    # ------------------------------------------------------------------ solving
    def update(self) -> None:
        """Solve with what was added since the last solve."""
        self.graph.update()

    def release_incremental(self) -> None:
        """Solve by one Gauss–Newton step of the whole graph at each later :meth:`update`, iSAM2
        freed (:meth:`~.graph.IncrementalGraph.release_incremental`)."""
        self.graph.release_incremental()

    def solve(self, final_batch: bool) -> dict[str, float]:
        """The final solve: Levenberg–Marquardt over the whole graph (its statistics returned) if
        ``final_batch``, else one more :meth:`update` (``{}`` returned)."""
        if final_batch:
            return self.graph.optimize_batch()
        self.graph.update()
        return {}

    def chi_square(self) -> tuple[float, int]:
        """χ² of the global graph at its current estimate and its degrees of freedom
        (:meth:`~.graph.IncrementalGraph.chi_square`): after the final solve, the statistic of
        the divergence test (:mod:`submap_slam.evaluation.health`)."""
        return self.graph.chi_square()

    def covariances(self) -> GlobalCovariances | None:
        """Marginal covariances of the bases and landmark variables, read off the joint
        covariance of each submap factor's variables at the current estimate; ``None``, with a
        warning recorded, when the graph is too ill-conditioned to factorise."""
        joints = self.graph.joint_covariances([list(s.factor.keys()) for s in self._submaps])
        if joints is None:
            return None
        bases: dict[int, np.ndarray] = {}
        landmarks: dict[int, np.ndarray] = {}
        for j, (fused, cov) in enumerate(zip(self._submaps, joints)):
            for n, i in enumerate((j, j + 1)):
                bases.setdefault(i, pose_cov_body_to_world(self.base(i)[2], cov[3 * n : 3 * n + 3, 3 * n : 3 * n + 3]))
            for n, key in enumerate(list(fused.factor.keys())[2:]):
                r = 6 + 2 * n
                landmarks.setdefault(key_index(key), cov[r : r + 2, r : r + 2])
        if not self._submaps:
            bases[0] = self._initial_cov
        return GlobalCovariances(bases, landmarks, joints)

    # ------------------------------------------------------------------ results
    def smooth(self, j: int, joint_cov: np.ndarray, first_pose: int, start_poses: np.ndarray,
               steps: Sequence[tuple[np.ndarray, np.ndarray]], detections: Sequence[tuple[int, np.ndarray, np.ndarray]],
               sensor) -> SmoothedSubmap:
        """Submap ``j``'s path and landmarks re-solved with the information of all other submaps
        as a prior on its factor's variables, which the solve holds at their global estimate
        (:func:`~.smoothing.smooth_submap`: both bases, and for :class:`JointFusion` its landmarks).

        Args:
            joint_cov: the joint covariance of its factor's variables (:attr:`GlobalCovariances.joints`).
            first_pose: index in the whole run of the submap's pose 0.
            start_poses: ``(k + 1, 3)`` initial guess of the path, world frame.
            steps: its ``k`` relative motions ``(δ (3,), Σ_tangent (3, 3))``.
            detections: ``(local pose index, z (n, 2), global landmark ids (n,))``.
            sensor: the observation model.

        Raises:
            RuntimeError: the local problem is ill-posed.
        """
        estimate = self.graph.estimate
        factor = self._submaps[j].factor
        joint = np.linalg.inv(joint_cov)
        own = factor.linearize(estimate).information()
        return smooth_submap(first_pose, start_poses, steps, detections, sensor, self._smoothing_landmarks(j),
                             list(factor.keys()), estimate, joint - own)

    @abstractmethod
    def _smoothing_landmarks(self, j: int) -> dict[int, np.ndarray]:
        """Initial guess ``{global id: (2,)}`` of submap ``j``'s landmarks for :meth:`smooth`."""

    def landmark_cross_covariances(self, canonical: Callable[[int], int],
                                   covariances: GlobalCovariances | None) -> tuple[np.ndarray, np.ndarray]:
        """Cross-covariances of pairs of global landmarks, where the strategy knows them.

        Returns ``(pairs (P, 2) int, cross (P, 2, 2) m²)``: canonical ids ``(a, b)`` and
        ``Cov(L_a, L_b)`` (world frame). Default: none (``(0, 2)``, ``(0, 2, 2)``)."""
        return np.zeros((0, 2), dtype=np.int64), np.zeros((0, 2, 2))

    @abstractmethod
    def landmark_map(self, canonical: Callable[[int], int], covariances: GlobalCovariances | None,
                     smoothed: Sequence[SmoothedSubmap] | None) -> LandmarkArrays:
        """The global landmark map, sorted by id.

        Args:
            canonical: global id → the id it was merged into (itself if none).
            covariances: from :meth:`covariances` (or the estimator's fallback), ``None`` if not computed.
            smoothed: the submaps from :meth:`smooth`, if smoothed.
        """


class JointFusion(FusionStrategy):
    """Submap joining: global landmark variables, one :func:`~.factors.submap_factor` per submap."""

    name = "joint"
    uses_loop_factors = False

    def _submap_factor(self, j, base, state, cov, global_ids, landmarks):
        for g, xy in zip(global_ids.tolist(), transform_points(base, landmarks)):
            if not self.graph.exists(landmark_key(g)):
                self.graph.insert(landmark_key(g), xy)
        keys = [landmark_key(g) for g in global_ids.tolist()]
        return submap_factor(base_key(j), base_key(j + 1), keys, state, cov)

    def merge_landmarks(self, g_new: int, g_old: int) -> bool:
        """A stiff equality factor ``L_new − L_old = 0`` (:data:`EQUALITY_SIGMA`), when both are variables."""
        if not (self.graph.exists(landmark_key(g_new)) and self.graph.exists(landmark_key(g_old))):
            return False
        self.graph.add(landmark_equality_factor(landmark_key(g_old), landmark_key(g_new), EQUALITY_SIGMA))
        return True

    def landmark_difference_covariances(self, pairs):
        if len(pairs) == 0:
            return np.zeros((0, 2, 2))
        joint = self.graph.pair_covariances([(landmark_key(int(a)), landmark_key(int(b))) for a, b in pairs])
        if joint is None:
            return None
        return joint[:, :2, :2] + joint[:, 2:, 2:] - joint[:, :2, 2:] - joint[:, 2:, :2]

    def _moved_landmarks(self, correction, landmark_ids):
        moved = {}
        for g in landmark_ids:
            if self.graph.exists(landmark_key(g)):
                moved[landmark_key(g)] = transform_points(correction, self.graph.point(landmark_key(g))[None])[0]
        return moved

    def _smoothing_landmarks(self, j):
        return {g: self.graph.point(landmark_key(g)) for g in self._submaps[j].global_ids.tolist()}

    def landmark_cross_covariances(self, canonical, covariances):
        """Every pair of landmarks of one submap factor, with the cross block of that factor's
        joint marginal (:attr:`GlobalCovariances.joints`; the same global quantity whichever
        factor holds the pair); none without the joints."""
        if covariances is None or covariances.joints is None:
            return super().landmark_cross_covariances(canonical, covariances)
        pairs, cross = [], []
        for fused, joint in zip(self._submaps, covariances.joints):
            ids = np.array([canonical(key_index(k)) for k in list(fused.factor.keys())[2:]], dtype=np.int64)
            a, b = np.triu_indices(len(ids), 1)
            keep = ids[a] != ids[b]
            a, b = a[keep], b[keep]
            blocks = joint[6:, 6:].reshape(len(ids), 2, len(ids), 2).transpose(0, 2, 1, 3)
            pairs.append(np.stack([ids[a], ids[b]], axis=1))
            cross.append(blocks[a, b])
        if not pairs:
            return super().landmark_cross_covariances(canonical, covariances)
        return np.concatenate(pairs).reshape(-1, 2), np.concatenate(cross).reshape(-1, 2, 2)

    def landmark_map(self, canonical, covariances, smoothed):
        """The landmark variables' estimate with their marginals (NaN without them). The smoothed
        paths were solved with the landmarks held there, so map and paths are one solution."""
        gids = sorted({canonical(g) for s in self._submaps for g in s.global_ids.tolist()})
        xy = np.array([self.graph.estimate.atPoint2(landmark_key(g)) for g in gids]).reshape(-1, 2)
        if covariances is not None and covariances.landmarks:
            cov = np.array([covariances.landmarks[g] for g in gids]).reshape(-1, 2, 2)
        else:
            cov = np.full((len(gids), 2, 2), np.nan)
        return np.array(gids, dtype=np.int64), xy, cov


class PoseGraphFusion(FusionStrategy):
    """A pose graph of the bases: relative-pose factors of the submaps' end poses and of loop closures."""

    name = "pose_graph"
    uses_loop_factors = True

    def _submap_factor(self, j, base, state, cov, global_ids, landmarks):
        return relative_pose_factor(base_key(j), base_key(j + 1), state[:3], cov[:3, :3])

    def add_loop_closure(self, i, j, transform, cov):
        """A relative-pose factor ``B_i → B_j`` under the robust kernel."""
        kernel, threshold = self._loop_noise
        self.graph.add(relative_pose_factor(base_key(i), base_key(j), transform, cov, kernel, threshold))

    def merge_landmarks(self, g_new: int, g_old: int) -> bool:
        """Nothing in the graph (there are no landmark variables): the ids are merged by the estimator."""
        return True

    def _smoothing_landmarks(self, j):
        fused = self._submaps[j]
        return dict(zip(fused.global_ids.tolist(), transform_points(self.base(j), fused.landmarks)))

    def landmark_map(self, canonical, covariances, smoothed):
        """Each submap's copy of a landmark moved by its base (covariance of the base added), the
        copies of one landmark fused by their information (their correlation ignored); with
        ``smoothed``, the copies of the smoothed solves instead, where there are any (two-lap
        toolbox world, 6 seeds: landmark RMSE 1.34–1.83× the batch optimum's, against 1.55–2.0×
        from the filtered copies; both overconfident)."""
        copies = []
        for j, fused in enumerate(self._submaps):
            base = self.base(j)
            base_cov = covariances.base_or_zero(j) if covariances is not None else np.zeros((3, 3))
            c, sn = np.cos(base[2]), np.sin(base[2])
            R = np.array([[c, -sn], [sn, c]])
            for g, p, p_cov in zip(fused.global_ids.tolist(), fused.landmarks, fused.landmark_covs):
                J_B, _ = compose_jacobians(base, np.array([*p, 0.0]))
                cov = R @ p_cov @ R.T + J_B[:2] @ base_cov @ J_B[:2].T
                copies.append((canonical(g), transform_points(base, p), cov))
        fused_map = information_fusion(copies)
        if smoothed is None:
            return fused_map
        copies = ((canonical(g), p, c) for s in smoothed
                  for g, p, c in zip(s.landmark_ids.tolist(), s.landmarks, s.landmark_covs))
        return information_fusion(copies, fused_map)


FUSION_STRATEGIES: dict[str, type[FusionStrategy]] = {cls.name: cls for cls in (JointFusion, PoseGraphFusion)}


def make_fusion(name: str, *args, **kwargs) -> FusionStrategy:
    """The strategy called ``name`` (a key of :data:`FUSION_STRATEGIES`), built with the
    arguments of :class:`FusionStrategy`."""
    if name not in FUSION_STRATEGIES:
        raise ValueError(f"unknown fusion strategy {name!r}; choose one of: {', '.join(FUSION_STRATEGIES)}")
    return FUSION_STRATEGIES[name](*args, **kwargs)


def information_fusion(copies: Iterable[tuple[int, np.ndarray, np.ndarray]],
                       fallback: LandmarkArrays | None = None) -> LandmarkArrays:
    """Fuse copies ``(global id, xy (2,), cov (2, 2))`` of landmarks by their information
    (their correlation ignored), sorted by id; landmarks of ``fallback`` without a copy are kept
    as they are."""
    info: dict[int, np.ndarray] = {}
    vec: dict[int, np.ndarray] = {}
    for g, xy, cov in copies:
        W = np.linalg.inv(cov)
        info[g] = info.get(g, 0) + W
        vec[g] = vec.get(g, 0) + W @ xy
    if fallback is not None:
        for g, xy, cov in zip(fallback[0].tolist(), fallback[1], fallback[2]):
            if g not in info:
                info[g], vec[g] = np.linalg.inv(cov), np.linalg.solve(cov, xy)
    gids = sorted(info)
    covs = np.array([np.linalg.inv(info[g]) for g in gids]).reshape(-1, 2, 2)
    xy = np.array([covs[k] @ vec[g] for k, g in enumerate(gids)]).reshape(-1, 2)
    return np.array(gids, dtype=np.int64), xy, covs
