"""A simulated 2D laser: rays cast into a world of walls (segments), poles (circles) and
reflectors (circles whose return has intensity), vectorised over beams × objects.

Units: m and rad. A scan is taken from a sensor pose ``[x, y, θ]`` in the world frame; beam
``i`` points at ``angles[i]`` in the sensor frame (0 ahead, counter-clockwise positive). A beam
that hits nothing within ``max_range``, or drops out, returns ``max_range`` with zero intensity
and hit kind :data:`NO_HIT`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

__all__ = ["LaserWorld", "LaserConfig", "Scan", "cast", "simulate_scan", "NO_HIT", "WALL", "POLE", "REFLECTOR"]

NO_HIT, WALL, POLE, REFLECTOR = -1, 0, 1, 2
"""What a beam hit (``Scan.hit_kind``)."""


@dataclass(frozen=True)
class LaserWorld:
    """The objects a laser sees, world frame.

    Attributes:
        walls: ``(w, 2, 2)`` m, segments ``[[x0, y0], [x1, y1]]``.
        poles: ``(p, 3)`` m, circles ``[x, y, radius]`` (no intensity).
        reflectors: ``(q, 3)`` m, circles ``[x, y, radius]`` returning ``reflector_intensity``.
    """

    walls: np.ndarray
    poles: np.ndarray
    reflectors: np.ndarray

    def __post_init__(self) -> None:
        for name, shape in (("walls", (2, 2)), ("poles", (3,)), ("reflectors", (3,))):
            value = np.asarray(getattr(self, name), dtype=float).reshape((-1, *shape))
            if not np.isfinite(value).all():
                raise ValueError(f"LaserWorld.{name} must be finite")
            if name != "walls" and np.any(value[:, 2] <= 0):
                raise ValueError(f"LaserWorld.{name}: every radius must be positive")
            object.__setattr__(self, name, value)


class LaserConfig(BaseModel):
    """The simulated laser.

    Attributes:
        angle_min, angle_max: rad, first and last beam in the sensor frame.
        resolution: rad between beams.
        max_range: m; beyond it no return.
        sigma_range: m, Gaussian range noise of a return.
        dropout: probability that a beam returns nothing.
        reflector_intensity: intensity of a reflector's return (others 0).
    """

    model_config = ConfigDict(frozen=True, extra="forbid", allow_inf_nan=False)

    angle_min: float = -0.5 * math.pi
    angle_max: float = 0.5 * math.pi
    resolution: float = Field(math.radians(0.5), gt=0)
    max_range: float = Field(30.0, gt=0)
    sigma_range: float = Field(0.02, ge=0)
    dropout: float = Field(0.0, ge=0, lt=1)
    reflector_intensity: float = Field(8192.0, gt=0)

    @property
    def angles(self) -> np.ndarray:
        """``(n,)`` rad, the beam angles."""
        n = int(math.floor((self.angle_max - self.angle_min) / self.resolution + 1e-9)) + 1
        return self.angle_min + self.resolution * np.arange(n)


@dataclass(frozen=True)
class Scan:
    """One simulated scan and what each beam hit (the truth for scoring extractors).

    Attributes:
        ranges, angles, intensity: ``(n,)`` m, rad, intensity.
        hit_kind: ``(n,)`` int, :data:`WALL`, :data:`POLE`, :data:`REFLECTOR` or :data:`NO_HIT`.
        hit_index: ``(n,)`` int, the row of the object hit in its ``LaserWorld`` array (−1: none).
        pose: ``(3,)`` the sensor's pose, world frame.
    """

    ranges: np.ndarray
    angles: np.ndarray
    intensity: np.ndarray
    hit_kind: np.ndarray
    hit_index: np.ndarray
    pose: np.ndarray


def _segment_hits(origin: np.ndarray, d: np.ndarray, walls: np.ndarray) -> np.ndarray:
    """``(n, w)`` distance along unit rays ``d (n, 2)`` from ``origin`` to each wall (inf: miss)."""
    if len(walls) == 0:
        return np.full((len(d), 0), np.inf)
    a, e = walls[:, 0], walls[:, 1] - walls[:, 0]  # (w, 2)
    ao = a - origin
    cross = lambda u, v: u[..., 0] * v[..., 1] - u[..., 1] * v[..., 0]  # noqa: E731
    denom = cross(d[:, None, :], e[None, :, :])  # (n, w)
    with np.errstate(divide="ignore", invalid="ignore"):
        t = cross(ao[None, :, :], e[None, :, :]) / denom  # along the ray
        u = cross(ao[None, :, :], d[:, None, :]) / denom  # along the wall
    hit = (np.abs(denom) > 1e-12) & (t > 0) & (u >= 0) & (u <= 1)
    return np.where(hit, t, np.inf)


def _circle_hits(origin: np.ndarray, d: np.ndarray, circles: np.ndarray) -> np.ndarray:
    """``(n, c)`` distance along unit rays to the near side of each circle (inf: miss or inside)."""
    if len(circles) == 0:
        return np.full((len(d), 0), np.inf)
    oc = circles[:, :2] - origin  # (c, 2)
    b = d @ oc.T  # (n, c) projection of the centre on the ray
    disc = b**2 - (oc**2).sum(axis=1) + circles[:, 2] ** 2
    with np.errstate(invalid="ignore"):
        t = b - np.sqrt(disc)
    return np.where((disc >= 0) & (t > 0), t, np.inf)


def cast(world: LaserWorld, pose: np.ndarray, angles: np.ndarray, max_range: float):
    """Noise-free ray casting: ``(ranges (n,), hit_kind (n,), hit_index (n,))`` from sensor ``pose``."""
    pose = np.asarray(pose, dtype=float)
    world_angles = pose[2] + np.asarray(angles, dtype=float)
    d = np.column_stack([np.cos(world_angles), np.sin(world_angles)])
    parts = [_segment_hits(pose[:2], d, world.walls), _circle_hits(pose[:2], d, world.poles),
             _circle_hits(pose[:2], d, world.reflectors)]
    kinds = np.concatenate([np.full(p.shape[1], k) for p, k in zip(parts, (WALL, POLE, REFLECTOR))]).astype(np.int64)
    rows = np.concatenate([np.arange(p.shape[1]) for p in parts]).astype(np.int64)
    dist = np.concatenate(parts, axis=1)
    if dist.shape[1] == 0:
        return np.full(len(d), max_range), np.full(len(d), NO_HIT), np.full(len(d), -1)
    best = np.argmin(dist, axis=1)
    r = dist[np.arange(len(d)), best]
    hit = r < max_range
    return np.where(hit, r, max_range), np.where(hit, kinds[best], NO_HIT), np.where(hit, rows[best], -1)


def simulate_scan(world: LaserWorld, pose: np.ndarray, config: LaserConfig, rng: np.random.Generator) -> Scan:
    """A noisy scan from sensor ``pose``: Gaussian range noise on returns (clipped to ≥ 0),
    dropouts with probability ``config.dropout``, reflector returns with intensity."""
    angles = config.angles
    r, kind, row = cast(world, pose, angles, config.max_range)
    drop = rng.random(len(r)) < config.dropout
    kind, row = np.where(drop, NO_HIT, kind), np.where(drop, -1, row)
    hit = kind != NO_HIT
    noisy = np.maximum(r + config.sigma_range * rng.standard_normal(len(r)), 0.0)
    ranges = np.where(hit, np.minimum(noisy, config.max_range), config.max_range)
    intensity = np.where(kind == REFLECTOR, config.reflector_intensity, 0.0)
    return Scan(ranges, angles, intensity, kind, row, np.asarray(pose, dtype=float).copy())
