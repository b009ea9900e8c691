"""Multi-robot datasets: several robots' step streams on one clock, and what the robots see of each other.

A :class:`MultiRobotDataset` holds one :class:`~submap_slam.stream.Dataset` per robot (its own
steps, models, start and truth, all truth in one world frame) and the robot-to-robot
detections (:class:`RobotDetections`): range and bearing from one robot's sensor to another
robot, at a time on the shared clock. Estimators get only the first robot's start
(:attr:`MultiRobotDataset.robots` ``[0].initial_pose``); every other robot's start is unknown
to them (``submap_slam/estimators/multirobot.py``). Loaders: ``submap_slam/datasets/mrclam_multi.py``
(MRCLAM, all five robots) and ``submap_slam/datasets/multirobot_sim.py`` (simulated).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .models import RangeBearingSensor
from .stream import Dataset

__all__ = ["RobotDetections", "MultiRobotDataset"]


@dataclass(frozen=True)
class RobotDetections:
    """Detections of robots by robots, sorted by time.

    Attributes:
        time: ``(n,)`` s, on the clock of the robots' ``Step.time``; each is the time of a step
            of the observer (the detection is taken at the pose that step reaches).
        observer: ``(n,)`` int, index (into :attr:`MultiRobotDataset.robots`) of the robot that saw.
        target: ``(n,)`` int, index of the robot seen (``!= observer``).
        range: ``(n,)`` m, from the observer's sensor to the target's centre.
        bearing: ``(n,)`` rad, counter-clockwise from the observer's x axis.
    """

    time: np.ndarray
    observer: np.ndarray
    target: np.ndarray
    range: np.ndarray
    bearing: np.ndarray

    def __post_init__(self) -> None:
        n = len(self.time)
        for name in ("observer", "target", "range", "bearing"):
            if len(getattr(self, name)) != n:
                raise ValueError(f"RobotDetections.{name}: {len(getattr(self, name))} entries for {n} times")
        if np.any(self.observer == self.target):
            raise ValueError("RobotDetections: a robot cannot detect itself (observer == target)")
        if n > 1 and np.any(np.diff(self.time) < 0):
            raise ValueError("RobotDetections.time must be sorted")

    def __len__(self) -> int:
        return len(self.time)

    @staticmethod
    def empty() -> "RobotDetections":
        return RobotDetections(np.zeros(0), np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros(0), np.zeros(0))

    @property
    def z(self) -> np.ndarray:
        """``(n, 2)`` ``[range, bearing]``."""
        return np.column_stack([self.range, self.bearing])

    def select(self, keep: np.ndarray) -> "RobotDetections":
        """The detections where ``keep`` (``(n,)`` bool) holds."""
        return RobotDetections(self.time[keep], self.observer[keep], self.target[keep], self.range[keep],
                               self.bearing[keep])


@dataclass(frozen=True)
class MultiRobotDataset:
    """Several robots in one world.

    Attributes:
        name: for tables and file names.
        robots: one dataset per robot, on one clock; their truths share one world frame.
        robot_names: ``(R,)`` names (``"robot1"`` …), for files and tables.
        detections: robot-to-robot detections.
        robot_sensor: noise model of those detections (σ of range and bearing; its
            ``max_range`` bounds them).
    """

    name: str
    robots: list[Dataset]
    robot_names: list[str]
    detections: RobotDetections
    robot_sensor: RangeBearingSensor

    def __post_init__(self) -> None:
        if not self.robots:
            raise ValueError("MultiRobotDataset needs at least one robot")
        if len(self.robot_names) != len(self.robots):
            raise ValueError(f"MultiRobotDataset: {len(self.robot_names)} names for {len(self.robots)} robots")
        n = len(self.robots)
        if len(self.detections) and (self.detections.observer.max() >= n or self.detections.target.max() >= n
                                     or min(self.detections.observer.min(), self.detections.target.min()) < 0):
            raise ValueError(f"MultiRobotDataset: a robot detection names a robot outside 0..{n - 1}")

    @property
    def num_robots(self) -> int:
        return len(self.robots)

    def without_detections(self) -> "MultiRobotDataset":
        """The same robots with no robot-to-robot detections (frames found from the maps only)."""
        return MultiRobotDataset(self.name, self.robots, self.robot_names, RobotDetections.empty(), self.robot_sensor)
