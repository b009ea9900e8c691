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

__all__ = ["LaserWorld", "LaserConfig", "Scan", "cast", "simulate_scan", "room_world", "true_walls", "true_points", "score_lines", "score_points", "LineScore", "PointScore", "NO_HIT", "WALL", "POLE", "REFLECTOR"]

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
    cross = lambda u, v: u[..., 0] * v[..., 1] - u[..., 1] * v[..., 0]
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


def room_world(rng: np.random.Generator, size: float = 20.0, boxes: int = 4, poles: int = 8, reflectors: int = 6) -> LaserWorld:
    """A random test world: a square room of side ``size`` m centred on the origin, ``boxes``
    rectangular obstacles (0.8–3 m sides, four walls each), ``poles`` (radius 0.05–0.3 m) and
    ``reflectors`` (radius 0.05 m), all inside the room and at least 1 m from the origin and from
    each other's centres."""
    half = size / 2
    walls = [[[-half, -half], [half, -half]], [[half, -half], [half, half]],
             [[half, half], [-half, half]], [[-half, half], [-half, -half]]]
    centres: list[np.ndarray] = []

    def place(margin: float) -> np.ndarray:
        while True:
            c = rng.uniform(-half + margin, half - margin, size=2)
            if np.hypot(*c) > 1.0 + margin and all(np.hypot(*(c - o)) > 1.0 + margin for o in centres):
                centres.append(c)
                return c

    for _ in range(boxes):
        w, h = rng.uniform(0.8, 3.0, size=2)
        c = place(max(w, h))
        x0, x1, y0, y1 = c[0] - w / 2, c[0] + w / 2, c[1] - h / 2, c[1] + h / 2
        walls += [[[x0, y0], [x1, y0]], [[x1, y0], [x1, y1]], [[x1, y1], [x0, y1]], [[x0, y1], [x0, y0]]]
    pole_rows = [[*place(0.5), rng.uniform(0.05, 0.3)] for _ in range(poles)]
    reflector_rows = [[*place(0.5), 0.05] for _ in range(reflectors)]
    return LaserWorld(np.array(walls), np.array(pole_rows).reshape(-1, 3), np.array(reflector_rows).reshape(-1, 3))


def true_walls(scan: Scan, world: LaserWorld, min_points: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The walls hit by at least ``min_points`` beams: ``(rows (k,) in ``world.walls``, rho (k,) m,
    alpha (k,) rad)``, each wall's line in the sensor frame (normal form, ρ ≥ 0)."""
    rows, counts = np.unique(scan.hit_index[scan.hit_kind == WALL], return_counts=True)
    rows = rows[counts >= min_points]
    walls = world.walls[rows]
    x, y, th = scan.pose
    c, s = math.cos(th), math.sin(th)
    local = (walls - [x, y]) @ np.array([[c, -s], [s, c]])  # world → sensor frame, (k, 2, 2)
    e = local[:, 1] - local[:, 0]
    alpha = np.arctan2(e[:, 0], -e[:, 1])  # normal of the direction e
    rho = local[:, 0, 0] * np.cos(alpha) + local[:, 0, 1] * np.sin(alpha)
    alpha = np.where(rho < 0, alpha + math.pi, alpha)
    return rows, np.abs(rho), np.arctan2(np.sin(alpha), np.cos(alpha))


def true_points(scan: Scan, world: LaserWorld, kinds: tuple[int, ...], min_points: int):
    """The circles of ``kinds`` (:data:`POLE`, :data:`REFLECTOR`) hit by at least ``min_points``
    beams: ``(centres (k, 2) m in the sensor frame, diameters (k,) m)``."""
    centres, diameters = [], []
    for kind in kinds:
        objects = world.poles if kind == POLE else world.reflectors
        rows, counts = np.unique(scan.hit_index[scan.hit_kind == kind], return_counts=True)
        rows = rows[counts >= min_points]
        x, y, th = scan.pose
        c, s = math.cos(th), math.sin(th)
        centres.append((objects[rows, :2] - [x, y]) @ np.array([[c, -s], [s, c]]))
        diameters.append(2 * objects[rows, 2])
    return np.concatenate(centres).reshape(-1, 2), np.concatenate(diameters)


@dataclass(frozen=True)
class LineScore:
    """Extracted lines of one scan against its walls (:func:`score_lines`).

    Attributes:
        walls: walls seen (by at least ``min_points`` beams); found: those with a correct line.
        extracted: lines extracted; correct: those on a seen wall within the tolerances.
        d_rho: ``(correct,)`` m, ``d_alpha``: ``(correct,)`` rad — extracted minus true.
        nees: ``(correct,)`` ``dᵀ Σ⁻¹ d`` of each correct line's error ``d = (Δρ, Δα)`` under its
            covariance ``Σ`` (χ²₂, mean 2, when the covariance is right).
    """

    walls: int
    found: int
    extracted: int
    correct: int
    d_rho: np.ndarray
    d_alpha: np.ndarray
    nees: np.ndarray


def score_lines(lines, scan: Scan, world: LaserWorld, min_points: int, rho_tol: float = 0.1,
                alpha_tol: float = math.radians(3.0)) -> LineScore:
    """Score ``lines`` (:class:`~submap_slam.features.LineFeatures` of ``scan``): a line is
    correct when most of its beams hit one seen wall and its ``(ρ, α)`` is within ``rho_tol`` m
    and ``alpha_tol`` rad of that wall's."""
    rows, rho, alpha = true_walls(scan, world, min_points)
    where = {int(r): i for i, r in enumerate(rows.tolist())}
    found, d_rho, d_alpha, nees = set(), [], [], []
    for k, (lo, hi) in enumerate(lines.beams.tolist()):
        hits = scan.hit_index[lo:hi + 1][scan.hit_kind[lo:hi + 1] == WALL]
        if len(hits) == 0:
            continue
        values, counts = np.unique(hits, return_counts=True)
        i = where.get(int(values[np.argmax(counts)]))
        if i is None:
            continue
        dr, da = lines.rho[k] - rho[i], math.remainder(lines.alpha[k] - alpha[i], 2 * math.pi)
        if abs(dr) <= rho_tol and abs(da) <= alpha_tol:
            found.add(i)
            d_rho.append(dr)
            d_alpha.append(da)
            d = np.array([dr, da])
            nees.append(float(d @ np.linalg.solve(lines.cov[k], d)))
    return LineScore(len(rows), len(found), len(lines), len(d_rho), np.array(d_rho), np.array(d_alpha), np.array(nees))


@dataclass(frozen=True)
class PointScore:
    """Point features of one scan against the true circles (:func:`score_points`).

    Attributes:
        true: circles seen; extracted: features; matched: pairs within the gate.
        position_error: ``(matched,)`` m; diameter_error: ``(matched,)`` m (extracted − true).
    """

    true: int
    extracted: int
    matched: int
    position_error: np.ndarray
    diameter_error: np.ndarray


def score_points(features, centres: np.ndarray, diameters: np.ndarray, gate: float = 0.3) -> PointScore:
    """Pair ``features`` (:class:`~submap_slam.features.PointFeatures`) with the true ``centres
    (k, 2)`` m (sensor frame) as mutual nearest neighbours within ``gate`` m."""
    xy = features.xy
    if len(xy) == 0 or len(centres) == 0:
        return PointScore(len(centres), len(xy), 0, np.zeros(0), np.zeros(0))
    dist = np.linalg.norm(xy[:, None, :] - centres[None, :, :], axis=2)
    near, back = dist.argmin(axis=1), dist.argmin(axis=0)
    pair = np.flatnonzero((back[near] == np.arange(len(xy))) & (dist[np.arange(len(xy)), near] <= gate))
    return PointScore(len(centres), len(xy), len(pair), dist[pair, near[pair]],
                      features.diameter[pair] - diameters[near[pair]])
