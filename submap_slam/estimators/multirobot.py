"""``multirobot``: several robots' submaps in one global graph, their relative frames unknown.

Each robot runs its own submap front end, a
:class:`~submap_slam.estimators.submap.SubmapEstimator` started at the origin of its own frame
(the first robot at the dataset's start: its frame is the world frame), read through
:class:`~submap_slam.estimators.multirobot_fronts.FrontEnd`: in this process, or each in a
process of its own (``submap_slam/estimators/multirobot_fronts.py``). Its closed submaps
enter one global graph (:class:`~submap_slam.fusion.multirobot.MultiRobotGraph`) once the robot
is **anchored**, i.e. once its frame in the world is known; until then its submaps are a
piece of their own (its front end's own graph). A robot is anchored by

- **its map**: the landmarks of its own map matched to the global map. With known ids the
  shared ids (at least ``min_shared``) are fitted by weighted least squares
  (:func:`~submap_slam.association.ccda.fit_se2`); without ids, CCDA **without a prior**
  (:func:`~submap_slam.association.ccda.match_maps`), accepted only when unambiguous (no second
  match on the global map with the matched landmarks taken out: a repeated layout gives two)
  and when ``pcm_agreement`` matches from successive closings agree pairwise (most landmarks
  they both pair are paired alike: a consistency test across hypotheses in the spirit of PCM;
  their transforms cannot be compared by their covariances, which ignore the front end's
  own drift between the two closings);
- **robot-to-robot detections** with an anchored robot, within the last ``anchor_window``
  seconds: the frame ``T`` minimising the whitened range-bearing residuals
  (:func:`~submap_slam.fusion.multirobot.robot_detection_error`) from several start headings,
  accepted when its χ² passes, its σ is below ``anchor_max_sigma_xy`` / ``anchor_max_sigma_theta``
  and no other local minimum also passes (one detection fixes position but not heading: two
  mutual detections, or a few over a short drive, fix both).

Once both robots of a detection are in the graph, it becomes a range-bearing factor between
their bases (gated at χ²₂ ``detection_gate`` against the current estimate). Without ids, each
anchored robot's later submaps are matched to the other robots' landmarks under the graph's
prior and matched landmarks are merged (an equality factor).

The estimator is not in the single-robot registry (``ESTIMATORS``): it takes several step
streams and the robot-to-robot detections, which the estimator contract does not have
(``submap_slam/multirobot_runner.py`` drives it).
"""

from __future__ import annotations

import bisect
import math
from dataclasses import dataclass, field
from typing import Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field
from scipy.optimize import least_squares
from scipy.stats import chi2

from ..association.ccda import REASON_AMBIGUOUS, CCDAConfig, fit_se2, match_maps
from ..fusion.multirobot import (
    MultiRobotGraph,
    robot_detection_error,
    robot_detection_noise,
)
from ..fusion.strategies import information_fusion
from ..geometry import (
    compose,
    compose_jacobians,
    inverse,
    rotation,
    transform_points,
    wrap_angle,
)
from ..models import RangeBearingSensor
from ..stream import Step
from .base import EstimatorSetup, LandmarkMap
from .multirobot_fronts import FrontEnd, LiveFrontEnd, own_frame_setups
from .submap import SubmapConfig

__all__ = ["MultiRobotConfig", "MultiRobotEstimator", "Anchor", "ID_STRIDE"]

ID_STRIDE = 1_000_000
"""Without ids, robot ``r``'s front-end landmark ``g`` is global landmark ``r·ID_STRIDE + g``."""


def _front_end_default() -> SubmapConfig:
    return SubmapConfig.model_validate({"covariances": False, "smooth_paths": False, "final_batch": False,
                                        "relocalisation": {"enabled": False}})


class MultiRobotConfig(BaseModel):
    """Settings of :class:`MultiRobotEstimator` (see the module docstring).

    Attributes:
        front_end: each robot's submap front end (its ``local.association.mode`` is the mode of
            the whole run: ``known`` shares landmark ids across robots). Its own final solve,
            covariances and smoothing are off by default: the global graph does that work.
        use_detections: use robot-to-robot detections (anchoring and factors).
        use_maps: anchor by matching maps.
        min_shared: known ids: landmarks shared with the global map to anchor by map.
        ccda: CCDA settings for the no-prior map match (unknown ids).
        pcm_agreement: unknown ids: mutually consistent map matches needed to anchor.
        anchor_confidence: χ² confidence of the fitted frame's residuals (map and detections).
        anchor_window: s, detections used to anchor are at most this old.
        anchor_min_detections: detections needed to anchor by detections.
        anchor_max_detections: the latest this many of them are used (the fit's cost).
        anchor_retry: s between two attempts to anchor a robot by detections (the fit's cost).
        anchor_max_sigma_xy: m, largest position σ of an accepted frame.
        anchor_max_sigma_theta: rad, largest heading σ of an accepted frame.
        detection_gate: χ²₂ confidence of the gate on a detection factor against the estimate.
        solver: of the global graph.
        parallel_front_ends: run each robot's front end in a process of its own
            (:class:`~submap_slam.estimators.multirobot_fronts.FrontEndProcesses`; read by
            :func:`~submap_slam.multirobot_runner.run_multirobot`): the same result, bit for bit.
    """

    model_config = ConfigDict(extra="forbid")

    front_end: SubmapConfig = Field(default_factory=_front_end_default)
    use_detections: bool = True
    use_maps: bool = True
    min_shared: int = Field(3, ge=2)
    ccda: CCDAConfig = Field(default_factory=CCDAConfig)
    pcm_agreement: int = Field(2, ge=1)
    anchor_confidence: float = Field(0.999, gt=0, lt=1)
    anchor_window: float = Field(30.0, gt=0)
    anchor_min_detections: int = Field(2, ge=1)
    anchor_max_detections: int = Field(20, ge=1)
    anchor_retry: float = Field(1.0, ge=0)
    anchor_max_sigma_xy: float = Field(0.5, gt=0)
    anchor_max_sigma_theta: float = Field(math.radians(5.0), gt=0)
    detection_gate: float = Field(0.9999, gt=0, lt=1)
    solver: Literal["isam2", "lm"] = "isam2"
    parallel_front_ends: bool = False

    @property
    def known(self) -> bool:
        return self.front_end.local.association.mode == "known"


@dataclass(frozen=True)
class Anchor:
    """How and when a robot's frame was found.

    Attributes:
        time: s, when it was accepted.
        how: ``"start"`` (the first robot), ``"map"`` or ``"detections"``.
        frame: ``(3,)`` the robot's own frame in the world (``world = frame ⊕ own``) at acceptance.
        cov: ``(3, 3)`` its covariance then.
        partner: the robots it was matched against (the anchored robots then).
    """

    time: float
    how: str
    frame: np.ndarray
    cov: np.ndarray
    partner: tuple[int, ...] = ()


@dataclass
class _Detection:
    time: float
    observer: int
    target: int
    z: np.ndarray  # (2,)
    pose_index: tuple[int, int]  # run pose index of observer, target
    own: tuple[tuple[np.ndarray, np.ndarray], tuple[np.ndarray, np.ndarray]]  # own-frame (pose, cov) of both
    used: bool = False


@dataclass
class _Robot:
    front: FrontEnd
    steps: int = 0  # poses processed (run pose index of the current pose)
    seen: int = 0  # closed submaps handled
    anchor: Anchor | None = None
    pending: Anchor | None = None  # accepted from detections, waiting for their submaps to close
    hypotheses: list = field(default_factory=list)  # map matches so far: {own id: global id}
    inserted: dict = field(default_factory=dict)  # front global id → global id used in the graph
    next_try: float = -math.inf  # time of the next attempt to anchor by detections
    first_poses: list = field(default_factory=list)  # first run pose of each handled submap (for bisection)


class MultiRobotEstimator:
    """Multi-robot submap SLAM (see the module docstring).

    Args:
        setups: one per robot; only ``setups[0]``'s start is used (the others start at their
            own origin, unknown).
        robot_sensor: noise of the robot-to-robot detections.
        config: :class:`MultiRobotConfig` or a dict of its fields.
        fronts: the robots' front ends, built on :func:`~submap_slam.estimators.multirobot_fronts.own_frame_setups`
            ``(setups)`` with ``config.front_end`` — e.g. replayed from worker processes
            (:class:`~submap_slam.estimators.multirobot_fronts.FrontEndProcesses`); by default
            each is a :class:`~submap_slam.estimators.multirobot_fronts.LiveFrontEnd` in this process.
    """

    def __init__(self, setups: list[EstimatorSetup], robot_sensor: RangeBearingSensor,
                 config: MultiRobotConfig | dict | None = None, fronts: list[FrontEnd] | None = None):
        self.config = config if isinstance(config, MultiRobotConfig) else MultiRobotConfig.model_validate(config or {})
        self.known = self.config.known
        self.robot_sensor = robot_sensor
        self.setups = setups
        if fronts is None:
            fronts = [LiveFrontEnd(own, self.config.front_end) for own in own_frame_setups(setups)]
        if len(fronts) != len(setups):
            raise ValueError(f"MultiRobotEstimator: {len(fronts)} front ends for {len(setups)} robots")
        self.robots: list[_Robot] = [_Robot(front) for front in fronts]
        self.graph = MultiRobotGraph(setups[0].initial_pose, setups[0].initial_cov, self.config.solver)
        self.robots[0].anchor = Anchor(0.0, "start", np.zeros(3), np.zeros((3, 3)))
        self.detections: list[_Detection] = []
        self._unused: list[_Detection] = []  # detections not yet factors (nor gated out)
        self.alias: dict[int, int] = {}  # global landmark id → the id it was merged into
        self.time = 0.0
        self.counts: dict[str, int] = {}
        self._base_covs: dict[tuple[int, int], np.ndarray] = {}

    # ----------------------------------------------------------------- input
    @property
    def sees_landmark_ids(self) -> bool:
        return self.known

    def process(self, robot: int, step: Step) -> np.ndarray:
        """Robot ``robot``'s next step (ids hidden unless known mode); its detections' labels."""
        state = self.robots[robot]
        labels = state.front.process(step)
        state.steps += 1
        self.time = max(self.time, step.time)
        self._handle_closings(robot)
        return labels

    def observe_robots(self, time: float, observer: int, target: int, z: np.ndarray) -> None:
        """Robot ``observer`` measured ``z`` = ``[range, bearing]`` to robot ``target`` at ``time``
        (after both robots' steps up to ``time`` were processed)."""
        if not self.config.use_detections:
            return
        o, t = self.robots[observer], self.robots[target]
        det = _Detection(time, observer, target, np.asarray(z, float), (o.steps, t.steps),
                         (o.front.current_pose(), t.front.current_pose()))
        self.detections.append(det)
        self._unused.append(det)
        self._count("robot_detections")
        for r in (observer, target):
            if self.robots[r].anchor is None and self.robots[r].pending is None:
                self._anchor_by_detections(r)

    def _count(self, key: str, n: int = 1) -> None:
        self.counts[key] = self.counts.get(key, 0) + n

    # ----------------------------------------------------------------- closings
    def _handle_closings(self, robot: int) -> None:
        state = self.robots[robot]
        while state.seen < len(state.front.submaps):
            submap = state.front.submaps[state.seen]
            state.seen += 1
            state.first_poses.append(submap.first_pose)
            if state.anchor is not None:
                self._insert(robot, submap)
                if not self.known:
                    self._match_anchored(robot)
                self._add_detection_factors()
                self.graph.update()
            elif state.pending is not None:
                self._try_pending(robot)
            elif self.config.use_maps:
                self._anchor_by_map(robot)

    def _gid(self, robot: int, g: int) -> int:
        """Global id of robot ``robot``'s front-end landmark ``g`` (aliases followed)."""
        g = self.robots[robot].front.canonical(g)
        gid = g if self.known else robot * ID_STRIDE + g
        while gid in self.alias:
            gid = self.alias[gid]
        return gid

    def _insert(self, robot: int, submap) -> None:
        state = self.robots[robot]
        fronts = [state.front.front_id(lb) for lb in submap.labels.tolist()]
        ids = np.array([self._gid(robot, g) for g in fronts], dtype=np.int64)
        self.graph.add_submap(robot, submap.state, submap.cov, ids)
        for g, gid in zip(fronts, ids.tolist()):
            state.inserted.setdefault(g, gid)
        # the front end's own merges since an id entered the graph: the same object, one variable
        for g, used in list(state.inserted.items()):
            now = self._gid(robot, g)
            if now != used and self.graph.merge_landmarks(used, now):
                state.inserted[g] = now
                self._count("front_end_merges")

    # ----------------------------------------------------------------- maps
    def _own_map(self, robot: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Robot ``robot``'s map in its own frame: global ids, positions, covariances (its
        submaps' copies moved by its front end's bases and fused by information)."""
        front = self.robots[robot].front
        copies = []
        for s in front.submaps:
            base = front.base(s.index)
            R = rotation(float(base[2]))
            xy = transform_points(base, s.landmarks)
            for lb, p, c in zip(s.labels.tolist(), xy, s.landmark_covs):
                copies.append((self._gid(robot, front.front_id(lb)), p, R @ c @ R.T))
        return information_fusion(copies)

    def _global_map(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The anchored robots' landmarks: the graph's estimate, covariances from their copies."""
        ids, covs = [], []
        for r, state in enumerate(self.robots):
            if state.anchor is None:
                continue
            for s in state.front.submaps[: self.graph.submaps.get(r, 0)]:
                base = self.graph.base(r, s.index)
                R = rotation(float(base[2]))
                for lb, c in zip(s.labels.tolist(), s.landmark_covs):
                    ids.append(self._gid(r, state.front.front_id(lb)))
                    covs.append(R @ c @ R.T)
        copies = [(g, self.graph.landmark(g), c) for g, c in zip(ids, covs) if self.graph.landmark(g) is not None]
        gids, _, cov = information_fusion(copies)
        xy = np.array([self.graph.landmark(int(g)) for g in gids]).reshape(-1, 2)
        return gids, xy, cov

    def _anchored(self) -> tuple[int, ...]:
        return tuple(r for r, s in enumerate(self.robots) if s.anchor is not None)

    def _frame_ok(self, cov: np.ndarray) -> bool:
        return (math.sqrt(max(np.linalg.eigvalsh(cov[:2, :2]))) <= self.config.anchor_max_sigma_xy
                and math.sqrt(cov[2, 2]) <= self.config.anchor_max_sigma_theta)

    def _anchor_by_map(self, robot: int) -> None:
        own_ids, own_xy, own_cov = self._own_map(robot)
        glob_ids, glob_xy, glob_cov = self._global_map()
        if len(own_ids) < 2 or len(glob_ids) < 2:
            return
        if self.known:
            shared, ia, ib = np.intersect1d(glob_ids, own_ids, return_indices=True)
            if len(shared) < self.config.min_shared:
                return
            fit = fit_se2(glob_xy[ia], glob_cov[ia], own_xy[ib], own_cov[ib])
            if fit is None:
                return
            frame, cov, stat, _ = fit
            if stat > chi2.ppf(self.config.anchor_confidence, 2 * len(shared) - 3) or not self._frame_ok(cov):
                self._count("map_anchor_rejected")
                return
            self._anchor(robot, Anchor(self.time, "map", frame, cov, self._anchored()))
            return
        match, info = match_maps(glob_xy, glob_cov, own_xy, own_cov, self.config.ccda)
        if match is None:
            if info["reason"] == REASON_AMBIGUOUS:
                self._count("map_match_ambiguous")
            return
        rest = np.setdiff1d(np.arange(len(glob_ids)), match.pairs[:, 0])
        if len(rest) >= 2:
            second, _ = match_maps(glob_xy[rest], glob_cov[rest], own_xy, own_cov, self.config.ccda)
            if second is not None:
                self._count("map_match_ambiguous")
                return
        if not self._frame_ok(match.covariance):
            return
        state = self.robots[robot]
        pairing = {int(own_ids[b]): int(glob_ids[a]) for a, b in match.pairs.tolist()}
        agree = [h for h in state.hypotheses if _pairings_agree(pairing, h, self.config.ccda.min_clique)]
        state.hypotheses.append(pairing)
        if len(agree) + 1 < self.config.pcm_agreement:
            self._count("map_hypotheses_waiting")
            return
        for a, b in match.pairs.tolist():
            self._merge_ids(int(own_ids[b]), int(glob_ids[a]))
        self._anchor(robot, Anchor(self.time, "map", match.transform, match.covariance, self._anchored()))

    def _merge_ids(self, g_new: int, g_old: int) -> None:
        if g_new != g_old and g_new not in self.alias:
            self.alias[g_new] = g_old
            self.graph.merge_landmarks(g_new, g_old)

    def _match_anchored(self, robot: int) -> None:
        """Unknown ids: the robot's newest submap's landmarks matched to the other anchored
        robots' landmarks under the graph's prior; matched pairs merged."""
        state = self.robots[robot]
        submap = state.front.submaps[state.seen - 1]
        own = {self._gid(robot, state.front.front_id(lb)) for lb in submap.labels.tolist()}
        glob_ids, glob_xy, glob_cov = self._global_map()
        others = np.array([g // ID_STRIDE != robot for g in glob_ids.tolist()], dtype=bool)
        mine = np.isin(glob_ids, list(own))
        if others.sum() < self.config.ccda.min_clique or mine.sum() < self.config.ccda.min_clique:
            return
        prior_cov = np.diag([0.25, 0.25, math.radians(5.0) ** 2])  # the points are already in the world frame
        match, _ = match_maps(glob_xy[others], glob_cov[others], glob_xy[mine], glob_cov[mine], self.config.ccda,
                              prior=np.zeros(3), prior_cov=prior_cov)
        if match is None:
            return
        oi, mi = glob_ids[others], glob_ids[mine]
        for a, b in match.pairs.tolist():
            if int(mi[b]) != int(oi[a]):
                self._merge_ids(int(mi[b]), int(oi[a]))
                self._count("cross_robot_merges")

    # ----------------------------------------------------------------- detections
    def _world_pose(self, robot: int, own_pose: np.ndarray, own_cov: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """An anchored robot's own-frame pose in the world, with its covariance (frame exact)."""
        frame = self._frame(robot)
        A = np.eye(3)
        A[:2, :2] = rotation(float(frame[2]))
        return compose(frame, own_pose), A @ own_cov @ A.T

    def _frame(self, robot: int) -> np.ndarray:
        """``(3,)`` the robot's own frame in the world: its latest base in the graph against the
        same base in its front end's graph."""
        n = self.graph.submaps.get(robot)
        if n is None:
            return self.robots[robot].anchor.frame
        return compose(self.graph.base(robot, n), inverse(self.robots[robot].front.base(n)))

    def _anchor_by_detections(self, robot: int, force: bool = False) -> None:
        cfg = self.config
        state = self.robots[robot]
        if not force and self.time < state.next_try:
            return
        state.next_try = self.time + cfg.anchor_retry
        rows = []
        for d in self.detections:
            if d.time < self.time - cfg.anchor_window or robot not in (d.observer, d.target):
                continue
            other = d.target if d.observer == robot else d.observer
            if self.robots[other].anchor is None:
                continue
            mine = 0 if d.observer == robot else 1
            rows.append((d, mine, self._world_pose(other, *d.own[1 - mine])))
        rows = rows[-cfg.anchor_max_detections:]
        if len(rows) < cfg.anchor_min_detections:
            return
        solutions = _fit_frame(rows, self.robot_sensor.R)
        if not solutions:
            return
        gate = chi2.ppf(cfg.anchor_confidence, max(2 * len(rows) - 3, 1))
        passing = [s for s in solutions if s[2] <= gate]
        if not passing:
            self._count("detection_anchor_rejected")
            return
        best = min(passing, key=lambda s: s[2])
        distinct = [s for s in passing if _mahalanobis(s[0], best[0], best[1]) > chi2.ppf(0.999, 3)]
        if distinct:
            self._count("detection_anchor_ambiguous")
            return
        if not self._frame_ok(best[1]):
            return
        anchored = tuple(sorted({(d.target if d.observer == robot else d.observer) for d, _, _ in rows}))
        self.robots[robot].pending = Anchor(self.time, "detections", best[0], best[1], anchored)
        self._try_pending(robot)

    def _try_pending(self, robot: int) -> None:
        """Insert a robot anchored by detections once some of them can be factors (their poses
        are in closed submaps) — the factors are then what holds it in the graph."""
        state = self.robots[robot]
        if state.pending is None:
            return
        ready = [d for d in self._unused if robot in (d.observer, d.target) and not d.used
                 and self._locate(robot, d.pose_index[0 if d.observer == robot else 1]) is not None
                 and self._located_in_graph(d.target if d.observer == robot else d.observer,
                                            d.pose_index[1 if d.observer == robot else 0])]
        if len(ready) < 2:
            return
        anchor, state.pending = state.pending, None
        self._anchor(robot, anchor)

    def _locate(self, robot: int, k: int):
        """The closed submap of robot ``robot`` holding its run pose ``k``, with the local pose
        and its covariance, or ``None``."""
        submaps = self.robots[robot].front.submaps
        j = bisect.bisect_right(self.robots[robot].first_poses, k) - 1
        if j < 0 or j >= len(submaps) or k > submaps[j].first_pose + len(submaps[j].poses) - 1:
            return None
        s = submaps[j]
        return s.index, s.poses[k - s.first_pose], s.pose_covs[k - s.first_pose]

    def _located_in_graph(self, robot: int, k: int) -> bool:
        where = self._locate(robot, k) if self.robots[robot].anchor is not None else None
        return where is not None and where[0] <= self.graph.submaps.get(robot, -1)

    def _add_detection_factors(self) -> None:
        gate = chi2.ppf(self.config.detection_gate, 2)
        waiting = [d for d in self._unused if not d.used]
        self._unused = waiting
        for d in waiting:
            a, b = self._locate(d.observer, d.pose_index[0]), self._locate(d.target, d.pose_index[1])
            if a is None or b is None or not (self._located_in_graph(d.observer, d.pose_index[0])
                                              and self._located_in_graph(d.target, d.pose_index[1])):
                continue
            d.used = True
            bo, bt = self.graph.base(d.observer, a[0]), self.graph.base(d.target, b[0])
            noise = robot_detection_noise(bo, bt, a[1], a[2], b[1], b[2], self.robot_sensor.R)
            e = robot_detection_error(bo, bt, a[1], b[1], d.z)
            if float(e @ np.linalg.solve(noise, e)) > gate:
                self._count("detection_factors_gated")
                continue
            self.graph.add_detection(d.observer, a[0], a[1], a[2], d.target, b[0], b[1], b[2], d.z, self.robot_sensor.R)
            self._count("detection_factors")

    # ----------------------------------------------------------------- anchoring
    def _anchor(self, robot: int, anchor: Anchor) -> None:
        state = self.robots[robot]
        state.anchor = anchor
        front = state.front
        self.graph.add_robot(robot, compose(anchor.frame, front.base(0)))
        for s in front.submaps[: state.seen]:
            self._insert(robot, s)
        self._add_detection_factors()
        self.graph.update()
        self._count(f"anchored_by_{anchor.how}")
        if self.config.use_detections:  # detections with this robot while it was unanchored can now anchor others
            for r, other in enumerate(self.robots):
                if other.anchor is None and other.pending is None:
                    self._anchor_by_detections(r, force=True)

    # ----------------------------------------------------------------- the end
    def finalize(self) -> None:
        for r, state in enumerate(self.robots):
            state.front.finalize()
            self._handle_closings(r)
        for r in range(len(self.robots)):  # a pending anchor whose detections closed only now
            self._try_pending(r)
        self._add_detection_factors()
        self.batch_stats = self.graph.solve()
        keys = [(r, i) for r in self.graph.submaps for i in range(self.graph.submaps[r] + 1)]
        covs = self.graph.base_covariances(keys)
        self._base_covs = dict(zip(keys, covs)) if covs is not None else {}

    def anchored(self, robot: int) -> bool:
        return self.graph.has_robot(robot)

    def frame(self, robot: int) -> tuple[np.ndarray, np.ndarray]:
        """The robot's start (first base) in the world and its marginal covariance (NaN if unanchored)."""
        if not self.anchored(robot):
            return np.full(3, np.nan), np.full((3, 3), np.nan)
        return self.graph.base(robot, 0), self._base_covs.get((robot, 0), np.full((3, 3), np.nan))

    def trajectory(self, robot: int) -> tuple[np.ndarray, np.ndarray]:
        """``(K + 1, 3)`` poses and ``(K + 1, 3, 3)`` covariances, world frame; an unanchored
        robot's are in its own frame (:meth:`anchored` says which)."""
        front = self.robots[robot].front
        if not self.anchored(robot):
            return front.trajectory()
        poses, covs = [self.graph.base(robot, 0)[None]], [self._base_covs.get((robot, 0), np.zeros((3, 3)))[None]]
        for s in front.submaps:
            base = self.graph.base(robot, s.index)
            base_cov = self._base_covs.get((robot, s.index), np.zeros((3, 3)))
            world = compose(base, s.poses[1:])
            c = []
            for p, pc in zip(s.poses[1:], s.pose_covs[1:]):
                J_B, J_p = compose_jacobians(base, p)
                c.append(J_B @ base_cov @ J_B.T + J_p @ pc @ J_p.T)
            poses.append(world)
            covs.append(np.array(c).reshape(-1, 3, 3))
        return np.concatenate(poses), np.concatenate(covs)

    def landmark_map(self) -> LandmarkMap:
        """Every landmark variable of the global graph (merged ids dropped), world frame."""
        ids = sorted({self._gid(r, g) for r, s in enumerate(self.robots) if self.anchored(r) for g in s.inserted})
        xy = np.array([self.graph.landmark(g) for g in ids]).reshape(-1, 2)
        covs = self.graph.landmark_covariances(ids) if ids else []
        cov = np.array(covs).reshape(-1, 2, 2) if covs is not None else np.full((len(ids), 2, 2), np.nan)
        return LandmarkMap(np.array(ids, dtype=np.int64), xy, cov)

    def final_labels(self, robot: int, labels: np.ndarray) -> np.ndarray:
        """Robot ``robot``'s detection labels (its front end's run labels) as global landmark ids."""
        front_ids = self.robots[robot].front.final_labels(labels)
        return np.array([self._gid(robot, int(g)) if g >= 0 else -1 for g in front_ids.tolist()], dtype=np.int64)

    def detection_edges(self) -> list[tuple[int, int, int, int]]:
        """``(observer, base, target, base)`` of every robot-to-robot factor in the graph."""
        return list(self.graph.detections)

    def diagnostics(self) -> dict:
        d = dict(self.counts)
        chi2_value, d["dof"] = self.graph.chi_square()
        d["final_error"] = chi2_value / 2
        d["warnings"] = "; ".join(self.graph.warnings)
        d["submaps"] = {r: len(s.front.submaps) for r, s in enumerate(self.robots)}
        return d


def _pairings_agree(a: dict[int, int], b: dict[int, int], min_common: int, fraction: float = 0.8) -> bool:
    """Two map matches (own id → global id) agree: at least ``min_common`` own landmarks in
    both, and ``fraction`` of those paired with the same global landmark."""
    common = a.keys() & b.keys()
    same = sum(a[g] == b[g] for g in common)
    return len(common) >= min_common and same >= fraction * len(common)


def _mahalanobis(a: np.ndarray, b: np.ndarray, cov: np.ndarray) -> float:
    e = np.asarray(a, float) - b
    e[2] = wrap_angle(e[2])
    return float(e @ np.linalg.solve(cov, e))


_S2 = np.array([[0.0, -1.0], [1.0, 0.0]])


def _fit_frame(rows, sensor_R: np.ndarray, starts: int = 8):
    """Frames ``T`` of an unanchored robot from detections with anchored ones (see the module
    docstring): local minima ``(T (3,), cov (3, 3), χ²)`` from ``starts`` start headings.

    ``rows``: ``(detection, mine, (world pose (3,), world cov (3, 3)) of the anchored robot)``,
    ``mine`` 0 when the unanchored robot observed, 1 when it was the target. The noise of each
    residual (``R`` plus both poses' covariances carried through, as in
    :func:`~submap_slam.fusion.multirobot.robot_detection_noise`) is evaluated at the start
    and again at the first solution, then held fixed."""
    zero = np.zeros(3)
    own = np.array([d.own[mine][0] for d, mine, _ in rows])  # (n, 3) own-frame poses of this robot
    own_cov = np.array([d.own[mine][1] for d, mine, _ in rows])
    other = np.array([P for _, _, (P, _) in rows])
    other_cov = np.array([C for _, _, (_, C) in rows])
    z = np.array([d.z for d, _, _ in rows])
    observes = np.array([mine == 0 for _, mine, _ in rows])  # this robot is the observer

    def poses(T):
        P = compose(T, own)
        po = np.where(observes[:, None], P, other)
        pt = np.where(observes[:, None], other, P)
        return P, po, pt

    def noises(T):
        P, po, pt = poses(T)
        A = np.eye(3)
        A[:2, :2] = rotation(float(T[2]))
        C = A @ own_cov @ A.T
        co = np.where(observes[:, None, None], C, other_cov)
        ct = np.where(observes[:, None, None], other_cov, C)
        out = []
        for k in range(len(rows)):
            _, _, _, L_o, L_t = robot_detection_error(zero, zero, po[k], pt[k], z[k], want_jacobians=True)
            S = sensor_R + L_o @ co[k] @ L_o.T + L_t @ ct[k] @ L_t.T
            out.append(np.linalg.cholesky(np.linalg.inv(S)).T)
        return np.array(out)

    def whitened(T, W):
        _, po, pt = poses(T)
        c, s = np.cos(po[:, 2]), np.sin(po[:, 2])
        dx, dy = pt[:, 0] - po[:, 0], pt[:, 1] - po[:, 1]
        lx, ly = c * dx + s * dy, -s * dx + c * dy
        e = np.column_stack([np.hypot(lx, ly) - z[:, 0], wrap_angle(np.arctan2(ly, lx) - z[:, 1])])
        return np.einsum("kij,kj->ki", W, e).reshape(-1)

    def jacobian(T, W):
        """``∂(whitened)/∂T`` ``(2n, 3)``: through ``P = T ⊕ own`` (``∂t(P)/∂T = [I, S R(φ) t_own]``,
        ``∂φ_P/∂T = [0, 0, 1]``) into ``d`` as in :func:`~submap_slam.fusion.multirobot.robot_detection_error`."""
        _, po, pt = poses(T)
        c, s = np.cos(po[:, 2]), np.sin(po[:, 2])
        Rt = np.stack([np.stack([c, s], -1), np.stack([-s, c], -1)], 1)  # (n, 2, 2) R(φ_o)ᵀ
        d = np.einsum("kij,kj->ki", Rt, pt[:, :2] - po[:, :2])
        r2 = np.sum(d**2, axis=1)
        r = np.sqrt(r2)
        D = np.stack([np.stack([d[:, 0] / r, d[:, 1] / r], -1), np.stack([-d[:, 1] / r2, d[:, 0] / r2], -1)], 1)
        lever = rotation(float(T[2])) @ _S2 @ own[:, :2].T  # (2, n): ∂t(P)/∂φ_T
        dP = np.zeros((len(own), 3, 3))
        dP[:, :2, :2] = np.eye(2)
        dP[:, :2, 2] = lever.T
        dP[:, 2, 2] = 1.0
        # observer rows: ∂d/∂P = [−Rᵀ, −S d]; target rows: ∂d/∂t(P) = Rᵀ (P's heading does not enter)
        dd_obs = np.concatenate([-Rt, np.stack([d[:, 1], -d[:, 0]], -1)[:, :, None]], axis=2)
        dd_tgt = np.concatenate([Rt, np.zeros((len(own), 2, 1))], axis=2)
        dd = np.where(observes[:, None, None], dd_obs, dd_tgt)
        J = np.einsum("kij,kjl,klm->kim", D, dd, dP)
        return np.einsum("kij,kjl->kil", W, J).reshape(-1, 3)

    d0, mine0, (P0, _) = rows[0]
    own0 = d0.own[mine0][0]
    solutions = []
    for phi in np.linspace(-math.pi, math.pi, starts, endpoint=False):
        if mine0 == 1:  # the anchored robot saw this one: its position is known
            angle = P0[2] + d0.z[1]
            pos = P0[:2] + d0.z[0] * np.array([math.cos(angle), math.sin(angle)])
        else:  # this one saw the anchored robot: its heading is phi + own heading
            angle = phi + own0[2] + d0.z[1]
            pos = P0[:2] - d0.z[0] * np.array([math.cos(angle), math.sin(angle)])
        T = np.array([*(pos - rotation(phi) @ own0[:2]), phi])
        try:
            for _ in range(2):  # noise at the start, then at the first solution
                fit = least_squares(whitened, T, jac=jacobian, args=(noises(T),), method="lm")
                T = fit.x.copy()
                T[2] = wrap_angle(T[2])
            cov = np.linalg.inv(fit.jac.T @ fit.jac)
        except np.linalg.LinAlgError:
            continue
        if np.all(np.isfinite(cov)):
            solutions.append((T, cov, float(fit.fun @ fit.fun)))
    return solutions
