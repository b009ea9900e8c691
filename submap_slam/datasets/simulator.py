"""Simulated 2D landmark worlds as :class:`~submap_slam.stream.Dataset` objects.

Scenarios, each described by a validated (pydantic) configuration:

* :class:`ToolboxWorldConfig` — the classic OpenSLAM EKF-SLAM toolbox (Bailey & Nieto): a car
  (:class:`~submap_slam.models.CarModel`) steered through the waypoints of a toolbox world file or
  of the built-in world, observing every few control steps.
* :class:`ProceduralWorldConfig` — large worlds for scaling studies: a unicycle robot
  (:class:`~submap_slam.models.UnicycleModel`) driving a square lattice of roads lined with
  thousands of landmarks, along a route of nested closed loops.
* :class:`CorridorWorldConfig` — a rectangular loop road whose two long sides are lined with
  landmarks, driven in laps; the worlds that break naive data association are presets of it:

  - :class:`DenseWorldConfig` (``sim:dense``): landmarks spaced like the sensor noise (mean
    nearest-neighbour distance about 0.8 m; a detection's 1σ cross-range error at the maximum
    range is 0.28 m), so that gates of neighbouring landmarks overlap;
  - :class:`AliasedWorldConfig` (``sim:aliased``): the landmark layout of each long side repeats
    with period ``period`` along it, so every place has identical twins ``period`` apart and a
    map matched without a (good) pose prior finds wrong but perfectly consistent
    correspondences.
* :class:`WaypointWorldConfig` — landmarks and a route given point by point, driven by the
  unicycle of the procedural and corridor worlds: any layout and trajectory shape a caller
  builds (``submap_slam/datasets/random_worlds.py`` draws them at random).

Association stressors available in every scenario: clutter and missed detections
(:class:`SensorConfig` ``clutter_rate``, ``p_detect``) and a kidnap (``kidnap_at_step``,
``kidnap_offset``: the robot is carried away in the middle of a step, and its odometry does not
tell; ``kidnap_at_step = 0`` is a kidnapped start — the robot is not where the estimator's
initial pose says).

:func:`simulate` turns any of them into a dataset. Conventions (those of :mod:`submap_slam.stream`):

* ``K`` steps and ``K + 1`` true poses; step ``k`` moves the robot from true pose ``k`` to true
  pose ``k + 1`` with the **true** control, exactly as the dataset's motion model predicts
  (``truth.poses[k + 1] == motion.predict(truth.poses[k], u_true[k], dt)``), except at the kidnap
  step ``k = kidnap_at_step``, where ``truth.poses[k + 1] == predict(...) ⊕ kidnap_offset``; its
  observations are taken at true pose ``k + 1``. Step ``k`` ends at time ``(k + 1)·dt`` s; pose 0
  is at time 0.
* ``Step.control`` is the measured control (odometry): the true control plus Gaussian noise
  ``N(0, Q)`` with ``Q`` the motion model's ``noise_cov`` (the config's sigmas).
* Visibility is decided on the **true** range and bearing (inside ``[min_range, max_range]`` and
  the field of view), then each visible landmark is detected with probability ``p_detect`` and
  its measurement gets Gaussian noise ``N(0, R)``; the bearing is wrapped to ``[-π, π)``. A noisy
  measurement may therefore fall slightly outside the limits (by a few σ), and a noisy range can be
  negative for a landmark within a few ``sigma_range`` of the robot.
* Clutter: a Poisson number (mean ``clutter_rate``) of false detections per scan, uniform in range
  over ``[min_range, max_range]`` and in bearing over the field of view, with ``UNKNOWN_ID``.
* The detections of a scan are ordered by measured bearing (as a sweeping sensor reports them), so
  their order says nothing about which are clutter.
* Landmark ``i`` of ``truth.landmarks`` has id ``i``; a detection's ``landmark_id`` is the id of the
  landmark it came from.
* Randomness: ``seed`` feeds independent streams (world layout, control noise, detection and
  measurement noise, clutter), so e.g. changing ``clutter_rate`` leaves the control noise unchanged.
  The same ``(config, seed)`` gives the same dataset.

Why one module of this size: every simulated world shares the sensor, the driving and the
noise streams; the worlds differ only in layout and route, a few dozen lines each.
"""

from __future__ import annotations

import math
import warnings
from pathlib import Path
from typing import Annotated, Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, model_validator
from scipy.spatial import cKDTree

from ..geometry import compose, wrap_angle
from ..models import CarModel, MotionModel, RangeBearingSensor, UnicycleModel
from ..stream import UNKNOWN_ID, Dataset, GroundTruth, Observations, Step
from .toolbox import default_world, load_toolbox_world

__all__ = [
    "SensorConfig",
    "ToolboxWorldConfig",
    "ProceduralWorldConfig",
    "CorridorWorldConfig",
    "DenseWorldConfig",
    "AliasedWorldConfig",
    "WaypointWorldConfig",
    "WorldConfig",
    "simulate",
]

_TWO_PI = 2.0 * math.pi

# Independent random streams drawn from one seed (see ``_rng``).
_STREAM_WORLD, _STREAM_CONTROL, _STREAM_SENSOR, _STREAM_CLUTTER = range(4)


class _Config(BaseModel):
    model_config = ConfigDict(frozen=True, extra="forbid", allow_inf_nan=False)


class SensorConfig(_Config):
    """Simulated range-bearing sensor mounted at the robot pose (the toolbox's sensor by default)."""

    sigma_range: float = Field(0.1, gt=0, description="m, standard deviation of the range noise")
    sigma_bearing: float = Field(math.radians(1.0), gt=0, description="rad, standard deviation of the bearing noise")
    max_range: float = Field(30.0, gt=0, description="m, landmarks farther away are not seen")
    min_range: float = Field(0.0, ge=0, description="m, landmarks nearer are not seen")
    field_of_view: float = Field(
        _TWO_PI, gt=0, le=_TWO_PI, description="rad, full opening angle centred on the heading (2π: all round)"
    )
    p_detect: float = Field(1.0, ge=0, le=1, description="probability of detecting a visible landmark in a scan")
    clutter_rate: float = Field(0.0, ge=0, description="mean number of false detections per scan (Poisson)")

    @model_validator(mode="after")
    def _check_range_limits(self) -> "SensorConfig":
        if self.min_range >= self.max_range:
            raise ValueError(f"min_range ({self.min_range}) must be below max_range ({self.max_range})")
        return self

    def sensor(self) -> RangeBearingSensor:
        """The matching observation model (noise ``R``, range limits, field of view)."""
        return RangeBearingSensor(
            sigma_range=self.sigma_range,
            sigma_bearing=self.sigma_bearing,
            max_range=self.max_range,
            min_range=self.min_range,
            field_of_view=self.field_of_view,
        )


class _WorldConfig(_Config):
    """Fields shared by every simulated world: the kidnap.

    Attributes:
        kidnap_at_step: step ``k`` during which the robot is kidnapped (``None``: never). The
            true pose ``k + 1`` is the motion model's prediction composed with ``kidnap_offset``;
            the measured control of step ``k`` is that of the motion alone (odometry does not
            report the jump), and the robot's controller carries on from where it lands. ``0``
            is a kidnapped start. It must be below the number of steps of the run.
        kidnap_offset: ``[m, m, rad]`` the jump, in the robot's frame at the end of the step's
            motion (``[5, 0, π/2]``: 5 m straight ahead, turned 90° to the left).
    """

    kidnap_at_step: int | None = Field(None, ge=0, description="step of the kidnap; None: no kidnap")
    kidnap_offset: tuple[float, float, float] = Field(
        (5.0, 0.0, 0.5 * math.pi), description="[m, m, rad], the jump in the robot frame"
    )

    @model_validator(mode="after")
    def _check_kidnap(self) -> "_WorldConfig":
        if self.kidnap_at_step is not None and not any(self.kidnap_offset):
            raise ValueError("kidnap_offset must not be zero when kidnap_at_step is set")
        return self


class ToolboxWorldConfig(_WorldConfig):
    """The classic EKF-SLAM toolbox scenario (``ekfslam_sim.m`` with its ``configfile.m``).

    A car of wheelbase ``wheelbase`` drives at constant ``speed`` from ``initial_pose`` through the
    waypoints in order, ``loops`` times, steered as the toolbox's ``compute_steering``: each control
    step the steering angle turns towards the bearing of the current waypoint by at most
    ``max_steer_rate·dt`` and is clipped to ``±max_steer``; a waypoint within ``waypoint_radius`` is
    reached and the next one becomes current. The run ends when the last waypoint of the last loop
    is reached (or after ``max_steps`` steps, with a warning). Observations are taken every
    ``observe_every`` steps (the other steps carry none).

    ``initial_pose`` defaults to the toolbox's start ``[0, 0, 0]`` (``xtrue = zeros(3,1)``), not to a
    waypoint: the toolbox worlds ``example_webmap`` and ``example_densemap`` begin with a drive from
    the origin onto their loop; the built-in world's loop starts and ends at the origin.
    """

    kind: Literal["toolbox"] = "toolbox"
    world_file: Path | None = Field(None, description="toolbox .mat world (lm, wp); None: the built-in world")
    initial_pose: tuple[float, float, float] = Field((0.0, 0.0, 0.0), description="[m, m, rad], world frame")
    loops: int = Field(1, ge=1, description="number of passes through the waypoint list")
    speed: float = Field(3.0, gt=0, description="m/s, commanded speed")
    wheelbase: float = Field(4.0, gt=0, description="m")
    max_steer: float = Field(math.radians(30.0), gt=0, lt=0.5 * math.pi, description="rad, steering limit")
    max_steer_rate: float = Field(math.radians(20.0), gt=0, description="rad/s, steering rate limit")
    waypoint_radius: float = Field(1.0, gt=0, description="m, distance at which a waypoint counts as reached")
    dt: float = Field(0.025, gt=0, description="s, control interval")
    observe_every: int = Field(8, ge=1, description="observations at every n-th step")
    sigma_v: float = Field(0.3, ge=0, description="m/s, standard deviation of the measured speed")
    sigma_steer: float = Field(math.radians(3.0), ge=0, description="rad, standard deviation of the measured steering")
    sensor: SensorConfig = Field(default_factory=SensorConfig)
    max_steps: int = Field(200_000, ge=1, description="safety bound on the number of steps")


class _RouteDrivingConfig(_WorldConfig):
    """The driving fields of the unicycle worlds (:class:`ProceduralWorldConfig`, :class:`CorridorWorldConfig`).

    A unicycle robot drives to the corners of a closed route in turn with a heading controller:
    with ``e`` the bearing error to the current corner and ``d`` the distance to it,
    ``ω = sign(e)·min(heading_gain·|e|, max_turn_rate)`` and
    ``v = min(speed·max(cos 2e, 0), max_turn_rate·d)``, zero for ``|e| ≥ 45°`` (it turns on the spot
    for sharp turns and U-turns, and slows before a corner so that its turning radius stays below
    the distance to it: it keeps within about a metre of the road centrelines at the default
    settings); a corner within ``waypoint_radius`` is reached. The true poses integrate these true
    controls with ``UnicycleModel.predict``. ``n_steps`` steps are simulated (cycling the route if
    it is longer than one pass); ``None`` ends the run when the route has been driven once.
    """

    speed: float = Field(2.0, gt=0, description="m/s, cruise speed")
    dt: float = Field(0.1, gt=0, description="s, control interval")
    max_turn_rate: float = Field(math.radians(30.0), gt=0, description="rad/s, turn-rate limit")
    heading_gain: float = Field(2.0, gt=0, description="1/s, turn rate per rad of heading error")
    waypoint_radius: float = Field(1.0, gt=0, description="m, distance at which a route corner counts as reached")
    n_steps: int | None = Field(None, ge=1, description="number of steps; None: one pass along the route")
    observe_every: int = Field(1, ge=1, description="observations at every n-th step")
    sigma_v: float = Field(0.05, ge=0, description="m/s, standard deviation of the measured speed")
    sigma_omega: float = Field(
        math.radians(0.5), ge=0, description="rad/s, standard deviation of the measured turn rate"
    )


class ProceduralWorldConfig(_RouteDrivingConfig):
    """A large road-lattice world for scaling studies.

    Roads run along the lines of an ``nx × ny`` square lattice of blocks of side ``block_size``
    (lattice nodes at ``(i·block_size, j·block_size)``, ``0 ≤ i ≤ nx``, ``0 ≤ j ≤ ny``). Landmarks
    are scattered uniformly, at ``landmark_density`` per m², over the band of points whose distance
    to the nearest road centreline lies in ``(clearance, band]``; ``nx`` and ``ny = nx`` or ``nx − 1``
    are chosen to bring the landmark count ``round(landmark_density · band area)`` closest to
    ``n_landmarks``.

    The route (closed, from and back to the origin) is a chain of closed loops of three sizes:
    first the whole lattice's perimeter, then, for each group of ``group_size × group_size`` blocks
    in boustrophedon order, a loop around the group followed by a loop around each of its blocks
    (also boustrophedon; counter-clockwise in eastward rows, clockwise in westward ones, which
    avoids most U-turns). It covers every road and drives most of them several times, far apart in
    time. Legs between loops follow the roads.

    A unicycle robot starts at the origin heading along the first road and drives the route with
    the heading controller of the unicycle worlds (its fields: ``speed``, ``dt``,
    ``max_turn_rate``, ``heading_gain``, ``waypoint_radius``, ``n_steps``, ``observe_every``,
    ``sigma_v``, ``sigma_omega``; see ``_RouteDrivingConfig``).
    """

    kind: Literal["procedural"] = "procedural"
    n_landmarks: int = Field(1000, ge=1, description="target landmark count; sets the lattice extent")
    landmark_density: float = Field(0.01, gt=0, description="landmarks per m² within the band")
    block_size: float = Field(40.0, gt=0, description="m, side of a lattice block")
    band: float | None = Field(None, gt=0, description="m, landmarks lie within this of a road; None: 0.6·max_range")
    clearance: float = Field(2.0, ge=0, description="m, no landmark nearer than this to a road centreline")
    group_size: int = Field(3, ge=2, description="blocks per side of the mid-size loops")
    sensor: SensorConfig = Field(default_factory=lambda: SensorConfig(max_range=15.0))

    @model_validator(mode="after")
    def _check_band(self) -> "ProceduralWorldConfig":
        if self.clearance >= self.landmark_band:
            raise ValueError(f"clearance ({self.clearance}) must be below band ({self.landmark_band})")
        if 2 * self.clearance >= self.block_size:
            raise ValueError(f"clearance ({self.clearance}) must be below half the block_size ({self.block_size})")
        return self

    @property
    def landmark_band(self) -> float:
        """m, the band half-width in use (``band``, or ``0.6·sensor.max_range`` when unset)."""
        return 0.6 * self.sensor.max_range if self.band is None else self.band


class CorridorWorldConfig(_RouteDrivingConfig):
    """A rectangular loop road lined with landmarks along its two long sides, driven in laps.

    The road is the rectangle with corners ``(0, 0)``, ``(length, 0)``, ``(length, width)``,
    ``(0, width)`` (m, world frame). A unicycle robot starts at the origin heading along +x and
    drives it counter-clockwise ``loops`` times with the heading controller of
    :class:`ProceduralWorldConfig` (same fields, same defaults; ``n_steps = None`` drives the
    ``loops`` laps once). Landmarks line the two long
    sides (the roads ``y = 0`` and ``y = width``, ``0 ≤ x < length``), on both sides of each
    road, at a lateral distance from its centreline in ``(clearance, band]``; the short sides
    have none, so the robot crosses them on odometry alone and every lap comes back with drift.

    Layout: with ``period = None`` each long side gets ``round(landmark_density · length ·
    2·(band − clearance))`` landmarks uniform over its band. With a ``period`` ``P`` (``length``
    must be a whole multiple of it) each long side gets one motif of
    ``round(landmark_density · P · 2·(band − clearance))`` landmarks uniform over ``x ∈ [0, P)``
    of its band, repeated ``length / P`` times: the landmark set is invariant under the shift
    ``(P, 0)`` wherever both copies lie inside ``[0, length)``, i.e. every place has identical
    twins ``P`` apart. The two sides' motifs are drawn independently.
    """

    kind: Literal["corridor"] = "corridor"
    length: float = Field(60.0, gt=0, description="m, long side of the loop (along x)")
    width: float = Field(20.0, gt=0, description="m, short side of the loop (along y)")
    landmark_density: float = Field(0.1, gt=0, description="landmarks per m² within the bands")
    band: float = Field(5.0, gt=0, description="m, landmarks lie within this of a long road's centreline")
    clearance: float = Field(1.0, ge=0, description="m, no landmark nearer than this to a road centreline")
    period: float | None = Field(None, gt=0, description="m, period of a repeated layout; None: no repetition")
    loops: int = Field(2, ge=1, description="laps of the loop")
    sensor: SensorConfig = Field(default_factory=lambda: SensorConfig(max_range=10.0))

    @model_validator(mode="after")
    def _check_layout(self) -> "CorridorWorldConfig":
        if self.clearance >= self.band:
            raise ValueError(f"clearance ({self.clearance}) must be below band ({self.band})")
        if 2 * self.band >= self.width:
            raise ValueError(f"width ({self.width}) must exceed twice the band ({self.band}): the sides' bands overlap")
        if self.period is not None:
            repeats = round(self.length / self.period)
            if repeats < 1 or abs(repeats * self.period - self.length) > 1e-9 * self.length:
                raise ValueError(f"period ({self.period}) must divide length ({self.length}) a whole number of times")
        return self


class DenseWorldConfig(CorridorWorldConfig):
    """``sim:dense``: the corridor with landmarks spaced like the sensor noise.

    Defaults: 0.5 landmarks per m² in 2 m strips either side of each long road (240 landmarks,
    about 0.8 m from their nearest neighbour on average — a little more than the
    ``0.5/√density`` = 0.71 m of uniform points in the plane, the strips being narrow) seen by a
    noisier, shorter-range sensor (σ 0.2 m, 2°, 8 m: a detection's cross-range σ is 0.28 m at
    8 m, so the 95 % gates of neighbouring landmarks overlap once the pose is uncertain too),
    about 24 detections per scan.
    """

    kind: Literal["dense"] = "dense"
    landmark_density: float = Field(0.5, gt=0, description="landmarks per m² within the bands")
    band: float = Field(3.0, gt=0, description="m, landmarks lie within this of a long road's centreline")
    sensor: SensorConfig = Field(
        default_factory=lambda: SensorConfig(max_range=8.0, sigma_range=0.2, sigma_bearing=math.radians(2.0))
    )


class AliasedWorldConfig(CorridorWorldConfig):
    """``sim:aliased``: the corridor with a layout repeated every ``period`` metres.

    Defaults: a motif of 2 landmarks along each long road (either side of it) every 2 m (30
    repeats along the 60 m sides; 120 landmarks, 1.7 m from their nearest neighbour on
    average), and odometry noisier than the corridor's (σ 0.1 m/s, 2°/s), so that when the
    robot comes back to a side after the landmark-free short sides its position along the
    corridor is uncertain by a fair fraction of a period: a matcher gated by that drifted pose,
    or one with no prior at all, can pair every landmark with its twin one period away — a
    hypothesis exactly as consistent as the true one. (Measured with submap SLAM in ``nn`` mode,
    ``dt = 0.2``, a scan every other step, seeds 0–3: two of the four runs fuse loop closures
    one period (2 m) off — 53 of 76 and 15 of 48 accepted closures — which the pairwise
    consistency check lets through because they agree with one another.)
    """

    kind: Literal["aliased"] = "aliased"
    period: float | None = Field(2.0, gt=0, description="m, period of the repeated layout")
    sigma_v: float = Field(0.1, ge=0, description="m/s, standard deviation of the measured speed")
    sigma_omega: float = Field(
        math.radians(2.0), ge=0, description="rad/s, standard deviation of the measured turn rate"
    )

    @model_validator(mode="after")
    def _check_period(self) -> "AliasedWorldConfig":
        if self.period is None:
            raise ValueError("period must be set for an aliased world (use sim:corridor for no repetition)")
        return self


class WaypointWorldConfig(_RouteDrivingConfig):
    """Landmarks and a route given point by point.

    A unicycle robot starts at ``route[0]`` heading towards ``route[1]`` and drives to the
    waypoints in turn with the heading controller of the unicycle worlds (its fields:
    ``speed``, ``dt``, ``max_turn_rate``, ``heading_gain``, ``waypoint_radius``, ``n_steps``,
    ``observe_every``, ``sigma_v``, ``sigma_omega``; see ``_RouteDrivingConfig``). With
    ``n_steps = None`` the run ends at the last waypoint; with ``n_steps`` set the route is
    cycled, and must then be closed (last waypoint equal to the first). Landmark ``i`` is
    ``landmarks[i]``.
    """

    kind: Literal["waypoints"] = "waypoints"
    landmarks: tuple[tuple[float, float], ...] = Field(..., min_length=1, description="[m, m] world frame")
    route: tuple[tuple[float, float], ...] = Field(..., min_length=2, description="[m, m] waypoints, world frame")
    sensor: SensorConfig = Field(default_factory=SensorConfig)

    @model_validator(mode="after")
    def _check_route(self) -> "WaypointWorldConfig":
        for i, (a, b) in enumerate(zip(self.route[:-1], self.route[1:])):
            if math.dist(a, b) <= self.waypoint_radius:
                raise ValueError(f"route: waypoints {i} and {i + 1} are within waypoint_radius ({self.waypoint_radius} m)")
        if self.n_steps is not None and self.route[-1] != self.route[0]:
            raise ValueError("route: with n_steps set the route is cycled and must end at its first waypoint")
        return self


WorldConfig = Annotated[
    ToolboxWorldConfig | ProceduralWorldConfig | CorridorWorldConfig | DenseWorldConfig | AliasedWorldConfig
    | WaypointWorldConfig,
    Field(discriminator="kind"),
]
"""Any world configuration, told apart by its ``kind`` field (for parsing config files)."""


def simulate(
    config: ToolboxWorldConfig | ProceduralWorldConfig | CorridorWorldConfig | WaypointWorldConfig, seed: int
) -> Dataset:
    """Simulate the world described by ``config``.

    Args:
        config: a :class:`ToolboxWorldConfig`, :class:`ProceduralWorldConfig`,
            :class:`CorridorWorldConfig` (or one of its presets) or :class:`WaypointWorldConfig`.
        seed: non-negative integer; the same ``(config, seed)`` gives the same dataset.

    Returns:
        A dataset with ``K`` steps, measured controls, observations with true landmark ids,
        the config's motion and sensor models, ``initial_pose`` = true pose 0, start time 0 s and
        ground truth (``K + 1`` true poses, all landmarks with ids ``0..M-1``), world frame.

    Raises:
        ValueError: ``kidnap_at_step`` is not below the number of steps of the run.
    """
    if isinstance(config, ToolboxWorldConfig):
        return _simulate_toolbox(config, seed)
    if isinstance(config, ProceduralWorldConfig):
        return _simulate_procedural(config, seed)
    if isinstance(config, CorridorWorldConfig):
        return _simulate_corridor(config, seed)
    if isinstance(config, WaypointWorldConfig):
        return _simulate_waypoints(config, seed)
    raise TypeError(
        "simulate() needs a ToolboxWorldConfig, ProceduralWorldConfig, CorridorWorldConfig or WaypointWorldConfig, "
        f"got {type(config).__name__}"
    )


def _rng(seed: int, stream: int) -> np.random.Generator:
    """The generator of one named random stream of ``seed``."""
    return np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(stream,)))


# --------------------------------------------------------------------------- toolbox world


def _simulate_toolbox(config: ToolboxWorldConfig, seed: int) -> Dataset:
    if config.world_file is None:
        landmarks_w, waypoints_w = default_world()
        world_name = "default"
    else:
        landmarks_w, waypoints_w = load_toolbox_world(config.world_file)
        world_name = config.world_file.stem
    motion = CarModel(wheelbase=config.wheelbase, sigma_v=config.sigma_v, sigma_steer=config.sigma_steer)
    poses_w, controls_true = _drive_toolbox(config, motion, waypoints_w)
    name = f"toolbox-{world_name}-seed{seed}"
    return _assemble(
        name, config, motion, config.sensor, poses_w, controls_true, config.dt, config.observe_every, landmarks_w, seed
    )


def _drive_toolbox(
    config: ToolboxWorldConfig, motion: CarModel, waypoints_w: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """True poses ``(K + 1, 3)`` and true controls ``(K, 2)`` ``[V m/s, γ rad]`` of the toolbox car."""
    dt = config.dt
    max_delta = config.max_steer_rate * dt
    radius2 = config.waypoint_radius**2
    waypoints = waypoints_w.tolist()
    pose = [float(v) for v in config.initial_pose]  # a list of floats: cheap scalar arithmetic
    poses, controls = [pose], []
    steer, target, loops_left = 0.0, 0, config.loops
    for _ in range(config.max_steps):
        wx, wy = waypoints[target]
        if (wx - pose[0]) ** 2 + (wy - pose[1]) ** 2 < radius2:
            target += 1
            if target == len(waypoints):
                loops_left -= 1
                if loops_left == 0:
                    break
                target = 0
            wx, wy = waypoints[target]
        delta = math.remainder(math.atan2(wy - pose[1], wx - pose[0]) - pose[2] - steer, _TWO_PI)
        steer = min(max(steer + min(max(delta, -max_delta), max_delta), -config.max_steer), config.max_steer)
        u = (config.speed, steer)
        pose = _kidnapped(config, len(controls), motion.predict(pose, u, dt).tolist())
        poses.append(pose)
        controls.append(u)
    else:
        warnings.warn(
            f"toolbox simulation stopped at max_steps={config.max_steps} before the last waypoint",
            RuntimeWarning,
            stacklevel=4,
        )
    return np.array(poses, dtype=float), np.array(controls, dtype=float).reshape(-1, 2)


# --------------------------------------------------------------------------- procedural world


def _simulate_procedural(config: ProceduralWorldConfig, seed: int) -> Dataset:
    nx, ny, count = _lattice_shape(config)
    landmarks_w = _band_landmarks(
        nx, ny, config.block_size, config.clearance, config.landmark_band, count, _rng(seed, _STREAM_WORLD)
    )
    route_w = _lattice_route(nx, ny, config.group_size) * config.block_size
    motion = UnicycleModel(sigma_v=config.sigma_v, sigma_omega=config.sigma_omega)
    poses_w, controls_true = _drive_route(config, motion, route_w)
    name = f"procedural-{nx}x{ny}-{count}lm-seed{seed}"
    return _assemble(
        name, config, motion, config.sensor, poses_w, controls_true, config.dt, config.observe_every, landmarks_w, seed
    )


def _dilated_lattice_area(nx: int, ny: int, block: float, radius: float) -> float:
    """m², area of the points within ``radius`` of the roads of an ``nx × ny`` lattice.

    The outer boundary is the lattice rectangle grown by ``radius`` with rounded corners; each
    block leaves a square hole of side ``block − 2·radius`` when that is positive.
    """
    width, height = nx * block, ny * block
    outer = (width + 2 * radius) * (height + 2 * radius) - (4.0 - math.pi) * radius**2
    return outer - nx * ny * max(block - 2 * radius, 0.0) ** 2


def _lattice_shape(config: ProceduralWorldConfig) -> tuple[int, int, int]:
    """``(nx, ny, landmark count)`` with ``ny ∈ {nx, nx − 1}`` closest to ``config.n_landmarks``."""
    block, inner, outer = config.block_size, config.clearance, config.landmark_band

    def count(nx: int, ny: int) -> int:
        area = _dilated_lattice_area(nx, ny, block, outer) - _dilated_lattice_area(nx, ny, block, inner)
        return max(1, round(config.landmark_density * area))

    # Per-block band area of a large lattice bounds the side length from above.
    per_block = max(block - 2 * inner, 0.0) ** 2 - max(block - 2 * outer, 0.0) ** 2
    n_max = math.isqrt(math.ceil(config.n_landmarks / (config.landmark_density * per_block))) + 2
    shapes = [(n, n) for n in range(1, n_max + 1)] + [(n + 1, n) for n in range(1, n_max + 1)]
    nx, ny = min(shapes, key=lambda s: (abs(count(*s) - config.n_landmarks), s))
    return nx, ny, count(nx, ny)


def _in_band(points_w: np.ndarray, nx: int, ny: int, block: float, inner: float, outer: float) -> np.ndarray:
    """``(N,)`` bool: points ``(N, 2)`` whose distance to the nearest road is in ``(inner, outer]``."""
    x, y = points_w[:, 0], points_w[:, 1]
    # Nearest vertical road segment x = i·block, 0 ≤ y ≤ ny·block, and likewise horizontal.
    dist_v = np.hypot(x - block * np.clip(np.rint(x / block), 0, nx), np.maximum(0.0, np.maximum(-y, y - ny * block)))
    dist_h = np.hypot(y - block * np.clip(np.rint(y / block), 0, ny), np.maximum(0.0, np.maximum(-x, x - nx * block)))
    dist = np.minimum(dist_v, dist_h)
    return (dist > inner) & (dist <= outer)


def _band_landmarks(
    nx: int, ny: int, block: float, inner: float, outer: float, count: int, rng: np.random.Generator
) -> np.ndarray:
    """``(count, 2)`` landmarks (m, world frame) uniform over the road band, by rejection sampling."""
    lower = np.array([-outer, -outer])
    upper = np.array([nx * block + outer, ny * block + outer])
    band_area = _dilated_lattice_area(nx, ny, block, outer) - _dilated_lattice_area(nx, ny, block, inner)
    acceptance = band_area / float(np.prod(upper - lower))
    chunks, have = [], 0
    while have < count:
        candidates = rng.uniform(lower, upper, size=(int(1.1 * (count - have) / acceptance) + 64, 2))
        accepted = candidates[_in_band(candidates, nx, ny, block, inner, outer)]
        chunks.append(accepted)
        have += len(accepted)
    return np.concatenate(chunks)[:count]


def _lattice_route(nx: int, ny: int, group: int) -> np.ndarray:
    """``(W, 2)`` lattice nodes ``(i, j)`` of the closed route; consecutive nodes share a road.

    Perimeter loop, then per group of ``group × group`` blocks (boustrophedon) the loop around
    the group and the loops around its blocks; starts and ends at ``(0, 0)``.
    """
    route = [(0, 0)]

    def go(i: int, j: int) -> None:
        # Along the current row road to column i, then along column road i to row j.
        ci, cj = route[-1]
        if ci != i:
            route.append((i, cj))
        if cj != j:
            route.append((i, j))

    def loop(i0: int, j0: int, i1: int, j1: int, counter_clockwise: bool) -> None:
        go(i0, j0)
        corners = [(i1, j0), (i1, j1), (i0, j1)]
        for i, j in corners if counter_clockwise else corners[::-1]:
            go(i, j)
        go(i0, j0)

    loop(0, 0, nx, ny, True)
    for gj, j0 in enumerate(range(0, ny, group)):
        j1 = min(j0 + group, ny)
        group_columns = list(range(0, nx, group))
        for i0 in group_columns if gj % 2 == 0 else group_columns[::-1]:
            i1 = min(i0 + group, nx)
            if (i1 - i0) * (j1 - j0) > 1:
                loop(i0, j0, i1, j1, True)
            for bj in range(j0, j1):
                eastward = (bj - j0) % 2 == 0
                for bi in range(i0, i1) if eastward else range(i1 - 1, i0 - 1, -1):
                    loop(bi, bj, bi + 1, bj + 1, eastward)
    go(0, 0)
    nodes = np.array(route, dtype=float)
    # Keep the corners only (and both ends): drop nodes passed straight through.
    d_in, d_out = np.diff(nodes[:-1], axis=0), np.diff(nodes[1:], axis=0)
    cross = d_in[:, 0] * d_out[:, 1] - d_in[:, 1] * d_out[:, 0]
    straight = (cross == 0) & (np.einsum("ij,ij->i", d_in, d_out) > 0)
    return nodes[np.concatenate([[True], ~straight, [True]])]


def _drive_route(
    config: _RouteDrivingConfig, motion: UnicycleModel, route_w: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """True poses ``(K + 1, 3)`` and true controls ``(K, 2)`` ``[v m/s, ω rad/s]`` along the
    route ``(W, 2)``, with the controller of :class:`_RouteDrivingConfig`; a route cycled
    (``config.n_steps`` set) must be closed (``route_w[-1] == route_w[0]``)."""
    dt, speed, gain, max_rate = config.dt, config.speed, config.heading_gain, config.max_turn_rate
    radius2 = config.waypoint_radius**2
    waypoints = route_w.tolist()
    (x0, y0), (x1, y1) = waypoints[0], waypoints[1]
    pose = [x0, y0, math.atan2(y1 - y0, x1 - x0)]  # a list of floats: cheap scalar arithmetic
    poses, controls = [pose], []
    if config.n_steps is None:
        # Guard against a controller that cannot follow the route (it does in a small multiple of this).
        length = float(np.sum(np.hypot(*np.diff(route_w, axis=0).T)))
        limit = 3 * math.ceil(length / (speed * dt)) + 1000
    else:
        limit = config.n_steps
    target = 1
    for _ in range(limit):
        wx, wy = waypoints[target]
        dx, dy = wx - pose[0], wy - pose[1]
        if dx * dx + dy * dy < radius2:
            target += 1
            if target == len(waypoints):
                if config.n_steps is None:
                    break
                target = 1  # the route is closed: waypoints[-1] == waypoints[0]
            wx, wy = waypoints[target]
            dx, dy = wx - pose[0], wy - pose[1]
        error = math.remainder(math.atan2(dy, dx) - pose[2], _TWO_PI)
        # Slow for heading errors (stop beyond 45°), and near a corner so that the turn radius
        # v/ω_max stays below the distance to it.
        v = min(speed * max(math.cos(min(2.0 * abs(error), math.pi)), 0.0), max_rate * math.hypot(dx, dy))
        u = (v, math.copysign(min(gain * abs(error), max_rate), error))
        pose = _kidnapped(config, len(controls), motion.predict(pose, u, dt).tolist())
        poses.append(pose)
        controls.append(u)
    else:
        if config.n_steps is None:
            raise RuntimeError(f"the robot did not complete the route within {limit} steps")
    return np.array(poses, dtype=float), np.array(controls, dtype=float).reshape(-1, 2)


# --------------------------------------------------------------------------- corridor worlds


def _simulate_corridor(config: CorridorWorldConfig, seed: int) -> Dataset:
    landmarks_w = _corridor_landmarks(config, _rng(seed, _STREAM_WORLD))
    corners = [(config.length, 0.0), (config.length, config.width), (0.0, config.width), (0.0, 0.0)]
    route_w = np.array([(0.0, 0.0)] + corners * config.loops)
    motion = UnicycleModel(sigma_v=config.sigma_v, sigma_omega=config.sigma_omega)
    poses_w, controls_true = _drive_route(config, motion, route_w)
    layout = f"P{config.period:g}-" if config.period is not None else ""
    name = f"{config.kind}-{config.length:g}x{config.width:g}-{layout}{len(landmarks_w)}lm-seed{seed}"
    return _assemble(
        name, config, motion, config.sensor, poses_w, controls_true, config.dt, config.observe_every, landmarks_w, seed
    )


def _corridor_landmarks(config: CorridorWorldConfig, rng: np.random.Generator) -> np.ndarray:
    """``(M, 2)`` landmarks (m, world frame) of a corridor world: side ``y = 0`` first, then
    ``y = width``; each side's landmarks sorted by x."""
    cell = config.length if config.period is None else config.period
    repeats = round(config.length / cell)
    count = round(config.landmark_density * cell * 2.0 * (config.band - config.clearance))
    sides = []
    for road_y in (0.0, config.width):
        x = rng.uniform(0.0, cell, count)
        y = road_y + rng.choice([-1.0, 1.0], count) * rng.uniform(config.clearance, config.band, count)
        motif = np.column_stack([x, y])[np.argsort(x, kind="stable")]
        sides.extend(motif + [k * cell, 0.0] for k in range(repeats))
    return np.concatenate(sides) if sides else np.zeros((0, 2))


# --------------------------------------------------------------------------- waypoint world


def _simulate_waypoints(config: WaypointWorldConfig, seed: int) -> Dataset:
    landmarks_w = np.array(config.landmarks, dtype=float).reshape(-1, 2)
    motion = UnicycleModel(sigma_v=config.sigma_v, sigma_omega=config.sigma_omega)
    poses_w, controls_true = _drive_route(config, motion, np.array(config.route, dtype=float))
    name = f"waypoints-{len(config.route)}wp-{len(landmarks_w)}lm-seed{seed}"
    return _assemble(
        name, config, motion, config.sensor, poses_w, controls_true, config.dt, config.observe_every, landmarks_w, seed
    )


# --------------------------------------------------------------------------- shared


def _kidnapped(config: _WorldConfig, step: int, pose: list[float]) -> list[float]:
    """``pose`` (the true pose reached by step ``step``), moved by the kidnap if it happens then."""
    if step != config.kidnap_at_step:
        return pose
    return compose(np.array(pose), np.array(config.kidnap_offset)).tolist()



def _observe(
    poses_w: np.ndarray, landmarks_w: np.ndarray, config: SensorConfig, seed: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Simulated scans at poses ``(N, 3)`` of landmarks ``(M, 2)`` (world frame, m/rad).

    Returns:
        ``(scan (n,), range (n,) m, bearing (n,) rad, landmark_id (n,))``: detection ``d`` was taken
        at ``poses_w[scan[d]]``; sorted by scan, then bearing.
    """
    sensor = config.sensor()
    pairs = cKDTree(poses_w[:, :2]).sparse_distance_matrix(
        cKDTree(landmarks_w), config.max_range, output_type="ndarray"
    )
    pairs = pairs[np.lexsort((pairs["j"], pairs["i"]))]  # a fixed order for the random draws
    scan, ids = pairs["i"], pairs["j"]
    delta = landmarks_w[ids] - poses_w[scan, :2]
    z_true = np.column_stack(
        [np.hypot(delta[:, 0], delta[:, 1]), wrap_angle(np.arctan2(delta[:, 1], delta[:, 0]) - poses_w[scan, 2])]
    )
    rng = _rng(seed, _STREAM_SENSOR)
    detected = sensor.in_view(z_true) & (rng.random(len(ids)) < config.p_detect)
    scan, ids, z_true = scan[detected], ids[detected], z_true[detected]
    noise = rng.standard_normal((len(ids), 2)) * [config.sigma_range, config.sigma_bearing]
    ranges = z_true[:, 0] + noise[:, 0]
    bearings = wrap_angle(z_true[:, 1] + noise[:, 1])

    rng = _rng(seed, _STREAM_CLUTTER)
    clutter_scan = np.repeat(np.arange(len(poses_w)), rng.poisson(config.clutter_rate, len(poses_w)))
    clutter_range = rng.uniform(config.min_range, config.max_range, len(clutter_scan))
    half_fov = 0.5 * config.field_of_view
    clutter_bearing = wrap_angle(rng.uniform(-half_fov, half_fov, len(clutter_scan)))

    scan = np.concatenate([scan, clutter_scan])
    ranges = np.concatenate([ranges, clutter_range])
    bearings = np.concatenate([bearings, clutter_bearing])
    ids = np.concatenate([ids, np.full(len(clutter_scan), UNKNOWN_ID)]).astype(np.int64)
    order = np.lexsort((bearings, scan))
    return scan[order], ranges[order], bearings[order], ids[order]


def _assemble(
    name: str,
    world: _WorldConfig,
    motion: MotionModel,
    sensor_config: SensorConfig,
    poses_w: np.ndarray,
    controls_true: np.ndarray,
    dt: float,
    observe_every: int,
    landmarks_w: np.ndarray,
    seed: int,
) -> Dataset:
    """The dataset of a simulated drive: noisy controls, scans every ``observe_every`` steps.

    Args:
        world: the world's configuration (its kidnap is checked against the run's length and
            named in the dataset's name).
        poses_w: ``(K + 1, 3)`` true poses, world frame.
        controls_true: ``(K, q)`` true controls; the measured ones add ``N(0, motion.noise_cov)``.
        landmarks_w: ``(M, 2)`` true landmarks, world frame, ids ``0..M-1``.
    """
    num_steps = len(controls_true)
    if world.kidnap_at_step is not None:
        if world.kidnap_at_step >= num_steps:
            raise ValueError(
                f"kidnap_at_step ({world.kidnap_at_step}) must be below the number of steps of the run ({num_steps})"
            )
        name = f"{name}-kidnap{world.kidnap_at_step}"
    cov = motion.noise_cov(np.zeros(motion.control_dim), dt)
    noise = _rng(seed, _STREAM_CONTROL).standard_normal(controls_true.shape) * np.sqrt(np.diag(cov))
    controls = controls_true + noise

    observing = np.arange(observe_every - 1, num_steps, observe_every)  # steps with a scan at pose k + 1
    scan, ranges, bearings, ids = _observe(poses_w[observing + 1], landmarks_w, sensor_config, seed)
    bounds = np.searchsorted(scan, np.arange(len(observing) + 1)).tolist()
    empty = Observations.empty()
    observations = [empty] * num_steps
    for n, k in enumerate(observing.tolist()):
        a, b = bounds[n], bounds[n + 1]
        observations[k] = Observations(ranges[a:b], bearings[a:b], ids[a:b])

    times = (np.arange(1, num_steps + 1) * dt).tolist()
    steps = [Step(time=t, dt=dt, control=u, observations=o) for t, u, o in zip(times, controls, observations)]
    truth = GroundTruth(poses=poses_w, landmark_ids=np.arange(len(landmarks_w), dtype=np.int64), landmarks=landmarks_w)
    return Dataset(
        name=name,
        motion=motion,
        sensor=sensor_config.sensor(),
        initial_pose=poses_w[0].copy(),
        steps=steps,
        truth=truth,
        start_time=0.0,
    )
