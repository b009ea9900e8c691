"""A simulated multi-robot world: N robots in one landmark field, starts unknown to each other.

Each robot is a :class:`~submap_slam.datasets.simulator.WaypointWorldConfig` drive (the unicycle
worlds' heading controller, odometry noise, range-bearing scans of the shared landmarks),
simulated with its own seed ``seed·1000 + r``; all robots share ``dt``, so their step times
coincide. Robot-to-robot detections are taken every ``robot_observe_every`` steps between the true poses of two
robots within ``robot_sensor``'s range and field of view, with its noise
(:class:`~submap_slam.multirobot.RobotDetections`).

Default layout: ``n_landmarks`` landmarks uniform on a square of side ``extent``; robot ``r``
drives a rectangular loop of ``loop_size`` around a centre on a circle of radius
``loop_offset`` about the field's centre, starting at a different corner and heading, so the
loops overlap in the middle. ``landmarks`` and ``routes`` override the layout (e.g. a repeated
layout for aliasing tests).
"""

from __future__ import annotations

import math
from dataclasses import replace
from typing import Any

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, model_validator

from ..geometry import wrap_angle
from ..models import RangeBearingSensor
from ..multirobot import MultiRobotDataset, RobotDetections
from .simulator import SensorConfig, WaypointWorldConfig, simulate

__all__ = ["MultiRobotWorldConfig", "simulate_multirobot", "multirobot_sim_kind"]

_STREAM_ROBOTS = 7919  # seed stream of the robot-to-robot detections and of the layout


class MultiRobotWorldConfig(BaseModel):
    """The simulated multi-robot world (see the module docstring).

    Attributes:
        num_robots: robots, ``R``.
        n_landmarks: landmarks of the default layout.
        extent: m, side of the default landmark square (centred on the origin).
        loop_size: m, side of each robot's square loop.
        loop_offset: m, distance of each loop's centre from the origin.
        landmarks: ``[m, m]`` points replacing the default layout (world frame), or ``None``.
        routes: one closed route per robot replacing the default loops, or ``None``.
        n_steps: steps per robot.
        dt: s.
        speed: m/s.
        sigma_v, sigma_omega: odometry noise (m/s, rad/s).
        sensor: the landmark sensor.
        robot_sigma_range, robot_sigma_bearing, robot_max_range: the robot-to-robot sensor
            (m, rad, m); detections every ``robot_observe_every`` scan steps.
    """

    model_config = ConfigDict(frozen=True, extra="forbid")

    num_robots: int = Field(3, ge=1, le=26)
    n_landmarks: int = Field(60, ge=1)
    extent: float = Field(40.0, gt=0)
    loop_size: float = Field(16.0, gt=2)
    loop_offset: float = Field(6.0, ge=0)
    landmarks: tuple[tuple[float, float], ...] | None = None
    routes: tuple[tuple[tuple[float, float], ...], ...] | None = None
    n_steps: int = Field(500, ge=1)
    dt: float = Field(0.1, gt=0)
    speed: float = Field(2.0, gt=0)
    sigma_v: float = Field(0.05, ge=0)
    sigma_omega: float = Field(math.radians(2.0), ge=0)
    sensor: SensorConfig = Field(default_factory=lambda: SensorConfig(max_range=10.0))
    robot_sigma_range: float = Field(0.1, gt=0)
    robot_sigma_bearing: float = Field(math.radians(1.0), gt=0)
    robot_max_range: float = Field(10.0, gt=0)
    robot_observe_every: int = Field(5, ge=1)

    @model_validator(mode="after")
    def _check_routes(self) -> "MultiRobotWorldConfig":
        if self.routes is not None and len(self.routes) != self.num_robots:
            raise ValueError(f"routes: {len(self.routes)} routes for num_robots = {self.num_robots}")
        return self


def _default_routes(config: MultiRobotWorldConfig) -> list[tuple[tuple[float, float], ...]]:
    """Square loops around centres on a circle, each started at a different corner."""
    h = 0.5 * config.loop_size
    corners = np.array([[-h, -h], [h, -h], [h, h], [-h, h]])
    routes = []
    for r in range(config.num_robots):
        phi = 2 * math.pi * r / config.num_robots
        centre = config.loop_offset * np.array([math.cos(phi), math.sin(phi)])
        loop = centre + np.roll(corners, -r, axis=0)
        if r % 2:
            loop = loop[::-1]
        route = [tuple(map(float, p)) for p in loop] + [tuple(map(float, loop[0]))]
        routes.append(tuple(route))
    return routes


def simulate_multirobot(config: MultiRobotWorldConfig, seed: int = 0) -> MultiRobotDataset:
    """Simulate the world of ``config``; the same ``(config, seed)`` gives the same dataset.

    Robot ``r``'s dataset has the landmarks' ids ``0..M-1`` (shared by all robots) and its true
    start as ``initial_pose``; the truth of every robot is in the one world frame.
    """
    rng = np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(_STREAM_ROBOTS,)))
    if config.landmarks is not None:
        landmarks = tuple(config.landmarks)
    else:
        landmarks = tuple(map(tuple, rng.uniform(-0.5, 0.5, (config.n_landmarks, 2)) * config.extent))
    routes = config.routes if config.routes is not None else _default_routes(config)
    robots = []
    for r, route in enumerate(routes):
        world = WaypointWorldConfig(landmarks=landmarks, route=route, n_steps=config.n_steps, dt=config.dt,
                                    speed=config.speed, sigma_v=config.sigma_v, sigma_omega=config.sigma_omega,
                                    sensor=config.sensor)
        data = simulate(world, seed * 1000 + r)
        robots.append(replace(data, name=f"robot{r + 1}"))
    robot_sensor = RangeBearingSensor(sigma_range=config.robot_sigma_range, sigma_bearing=config.robot_sigma_bearing,
                                      max_range=config.robot_max_range)
    detections = _robot_detections(robots, robot_sensor, config.robot_observe_every, rng)
    name = f"multirobot-{config.num_robots}r-{len(landmarks)}lm-seed{seed}"
    return MultiRobotDataset(name, robots, [d.name for d in robots], detections, robot_sensor)


def _robot_detections(robots, sensor: RangeBearingSensor, every: int, rng: np.random.Generator) -> RobotDetections:
    """Noisy range-bearing detections between true poses at common scan steps (see the module docstring)."""
    K = min(len(d.steps) for d in robots)
    scan_steps = np.arange(every - 1, K, every)
    rows = []
    for k in scan_steps.tolist():
        poses = np.array([d.truth.poses[k + 1] for d in robots])
        for a in range(len(robots)):
            for b in range(len(robots)):
                if a == b:
                    continue
                d = poses[b, :2] - poses[a, :2]
                z = np.array([math.hypot(*d), float(wrap_angle(math.atan2(d[1], d[0]) - poses[a, 2]))])
                if sensor.in_view(z[None])[0]:
                    rows.append((robots[a].steps[k].time, a, b, *z))
    if not rows:
        return RobotDetections.empty()
    table = np.array(rows, dtype=float)
    noise = rng.standard_normal((len(table), 2)) * [sensor.sigma_range, sensor.sigma_bearing]
    return RobotDetections(table[:, 0], table[:, 1].astype(np.int64), table[:, 2].astype(np.int64),
                           table[:, 3] + noise[:, 0], wrap_angle(table[:, 4] + noise[:, 1]))


def multirobot_sim_kind(arg: str, options: dict[str, Any]) -> MultiRobotWorldConfig:
    """msim:WORLD — a simulated multi-robot world (msim:default; options: MultiRobotWorldConfig's fields)."""
    if arg not in ("", "default"):
        raise ValueError(f"msim: unknown multi-robot world {arg!r}; the only one is 'default'")
    return MultiRobotWorldConfig.model_validate(options)
