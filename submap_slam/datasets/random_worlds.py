"""Random simulated worlds: every parameter drawn from a stated range, deterministic per seed.

:func:`random_world_config` draws a :class:`~submap_slam.datasets.simulator.WaypointWorldConfig`
(landmarks and a route given point by point, driven by the unicycle controller of the
simulator) from one seed; :func:`random_world` simulates it (the simulator's noise streams use
the same seed); :func:`draw_parameters` gives the drawn values alone
(:class:`RandomWorldParameters`). The same seed gives the same world on every machine (numpy's
``PCG64`` from ``SeedSequence(seed, spawn_key=(WORLD_STREAM,))``). There is never a kidnap.

The ranges (:data:`RANGES`; "log" marks a log-uniform draw, else uniform; a ``*`` marks a value
that the caps below may lower, never below the range's low end), chosen wider than the worlds of
``tests/`` and ``benchmarks/`` (toolbox, procedural, corridor, dense and aliased worlds: sensor
range 5-30 m all round, σ 0.1-0.3 m and 0.6-2°, detection probability 0.5-1, clutter 0-3 a
scan, 4-24 detections a scan, heading noise 0.1-0.45°/√m):

====================================  ==============================  ===========================================
parameter                             range                           notes
====================================  ==============================  ===========================================
``max_range``                         5 – 40 m (log)
``min_range``                         0 – 0.1 · ``max_range``
``field_of_view``                     90° – 270°, or 360°             360° with probability 0.4
``sigma_range``                       0.02 – 0.5 m (log)
``sigma_bearing``                     0.25° – 3° (log)
``p_detect``                          0.5 – 1
``clutter_rate``                      0 – 5 a scan                    0 with probability 1/3
``detections_per_scan``               2 – 20 (log) *                  expected, of a uniform field; sets density
``landmark_density``                  0.0002 – 0.5 /m² (follows)      ≤ 0.5 and ≤ 1/(16 σ²), σ = max(σ_r, ½ r σ_β)
``region_to_range``                   2.5 – 6 *                       side of the route's square ÷ ``max_range``
``step_length``                       0.1 – 1 m (log) *               after the caps 0.05 – min(2, ¼ range)
``dt``                                0.1 – 0.5 s                     ``speed = step_length / dt``
``observe_every``                     1 – 3 steps *                   lowered until a scan is ≤ ¼ range apart
``max_turn_rate``                     20° – 90° /s *                  raised so that turning is ≤ ½ the steps
``sigma_v_fraction``                  0.005 – 0.15 (log)              ``sigma_v = fraction · speed``
``heading_noise``                     0.05° – 1.5° /√m (log)          ``sigma_omega = heading_noise·√step / dt``
``clearance``                         0.5 – 2 m                       no landmark nearer the route
``holes``                             0, 1 or 2                       probabilities 0.4, 0.4, 0.2
``hole_radius``                       0.75 – 1.75 · ``max_range``     landmark-free discs centred on the route,
                                                                      at most 0.3 · region side
====================================  ==============================  ===========================================

Layouts (``layout``, equally likely), over the route's square grown by half a sensor range:
``uniform`` (a uniform random field), ``grid`` (a square lattice, randomly rotated and offset,
jittered by ``grid_jitter`` 0 – 0.1 of its spacing: places alike), ``clusters`` (Gaussian clumps
of ``cluster_size`` 4 – 15 landmarks on average, spread ``cluster_spread`` 0.03 – 0.15 ·
``max_range``, at uniform centres; at least three clumps) and ``corridor`` (a uniform field kept only within
``corridor_band`` 0.3 – 0.8 · ``max_range`` of the route: nothing to see off the path).

Routes (``route``, equally likely), in the square ``[0, L]²``, ``L = region_to_range ·
max_range``: ``loops`` (a rectangle of sides 0.5 – 1 · L, or a convex polygon of 5 – 8 corners
on an ellipse, driven ``laps`` 1 – 3 times), ``figure_eight`` (two rectangular lobes through the
centre, ``laps`` 1 – 2), ``lawnmower`` (lanes ``lane_spacing`` 0.5 – 1.5 · ``max_range`` apart,
then back to the start along the edge, then with probability ½ the same lanes crosswise) and
``tour`` (``tour_waypoints`` 5 – 10 random waypoints, then ``revisits`` 2 – that many of them
again in a random order, then back to the start).

Caps (what bounds a run's cost; arguments of the functions, defaults :data:`MAX_LANDMARKS` = 400
and :data:`MAX_STEPS` = 3000): at most ``max_landmarks`` landmarks in a uniform field — the
region shrinks (to 2.5 ranges) and then the density drops — and about ``max_steps`` steps (route
length ÷ step, plus the turns on the spot, at most half of them: the turn rate rises to 90°/s) —
the step grows (to its cap) and then the region shrinks; at least
:data:`MIN_STEPS` = 300 — the step shrinks (to 0.05 m). A world is a function of its seed and
its caps.
"""

from __future__ import annotations

import math
from dataclasses import replace
from typing import Literal

import numpy as np
from pydantic import BaseModel, ConfigDict

from ..stream import Dataset
from .simulator import SensorConfig, WaypointWorldConfig, simulate

__all__ = [
    "RANGES",
    "MAX_LANDMARKS",
    "MAX_STEPS",
    "MIN_STEPS",
    "LAYOUTS",
    "ROUTES",
    "RandomWorldParameters",
    "draw_parameters",
    "random_world_config",
    "random_world",
]

WORLD_STREAM = 7001
"""Spawn key of the world's random stream (apart from the simulator's own streams of the seed)."""

LAYOUTS = ("uniform", "grid", "clusters", "corridor")
ROUTES = ("loops", "figure_eight", "lawnmower", "tour")

RANGES: dict[str, tuple[float, float]] = {
    "max_range": (5.0, 40.0),
    "min_range_fraction": (0.0, 0.1),
    "field_of_view_deg": (90.0, 360.0),
    "sigma_range": (0.02, 0.5),
    "sigma_bearing_deg": (0.25, 3.0),
    "p_detect": (0.5, 1.0),
    "clutter_rate": (0.0, 5.0),
    "detections_per_scan": (2.0, 20.0),
    "landmark_density": (0.0002, 0.5),
    "region_to_range": (2.5, 6.0),
    "step_length": (0.05, 2.0),
    "dt": (0.1, 0.5),
    "observe_every": (1, 3),
    "max_turn_rate_deg": (20.0, 90.0),
    "sigma_v_fraction": (0.005, 0.15),
    "heading_noise_deg": (0.05, 1.5),
    "clearance": (0.5, 2.0),
    "holes": (0, 2),
    "hole_radius_to_range": (0.75, 1.75),
    "laps": (1, 3),
    "tour_waypoints": (5, 10),
    "lane_spacing_to_range": (0.5, 1.5),
    "grid_jitter": (0.0, 0.1),
    "cluster_size": (4.0, 15.0),
    "cluster_spread_to_range": (0.03, 0.15),
    "corridor_band_to_range": (0.3, 0.8),
}
"""``name → (low, high)`` of every numeric parameter of :class:`RandomWorldParameters` (module
docstring: how each is drawn). A layout's or route's own parameters are ``None`` for the others."""

MAX_LANDMARKS, MAX_STEPS, MIN_STEPS = 400, 3000, 300
_MARGIN = 0.5  # of max_range: landmarks lie in the route's square grown by this
_HOLE_SHARE = 0.3  # a hole's radius is at most this share of the region side


class RandomWorldParameters(BaseModel):
    """What was drawn for one seed (units in the names; ranges: :data:`RANGES`).

    ``landmarks`` and ``steps_estimate`` are the outcome (landmark count; route length ÷ step
    plus the turns on the spot at the corners); the simulated run's step count is close to the
    latter (the controller cuts corners and slows before them).
    """

    model_config = ConfigDict(frozen=True, extra="forbid")

    seed: int
    layout: Literal["uniform", "grid", "clusters", "corridor"]
    route: Literal["loops", "figure_eight", "lawnmower", "tour"]
    max_range: float
    min_range_fraction: float
    field_of_view_deg: float
    sigma_range: float
    sigma_bearing_deg: float
    p_detect: float
    clutter_rate: float
    detections_per_scan: float
    landmark_density: float
    region_to_range: float
    step_length: float
    dt: float
    speed: float
    observe_every: int
    max_turn_rate_deg: float
    sigma_v_fraction: float
    sigma_v: float
    heading_noise_deg: float
    sigma_omega_deg: float
    clearance: float
    holes: int
    hole_radius_to_range: float | None
    laps: int | None
    tour_waypoints: int | None
    revisits: int | None
    lane_spacing_to_range: float | None
    crosswise: bool | None
    grid_jitter: float | None
    cluster_size: float | None
    cluster_spread_to_range: float | None
    corridor_band_to_range: float | None
    landmarks: int
    steps_estimate: int

    @property
    def region(self) -> float:
        """m, side of the route's square."""
        return self.region_to_range * self.max_range


def _log_uniform(rng: np.random.Generator, low: float, high: float) -> float:
    return float(math.exp(rng.uniform(math.log(low), math.log(high))))


def _draw(rng: np.random.Generator, name: str, log: bool = False) -> float:
    low, high = RANGES[name]
    return _log_uniform(rng, low, high) if log else float(rng.uniform(low, high))


def _integer(rng: np.random.Generator, name: str) -> int:
    low, high = RANGES[name]
    return int(rng.integers(low, high + 1))


# --------------------------------------------------------------------------- routes


def _route_shape(rng: np.random.Generator, route: str) -> dict:
    """The route's own random choices (independent of the world's scale)."""
    shape: dict = {"laps": None, "tour_waypoints": None, "revisits": None, "lane_spacing_to_range": None,
                   "crosswise": None}
    if route == "loops":
        shape["laps"] = _integer(rng, "laps")
        polygon = rng.random() < 0.5
        shape["_polygon"] = polygon
        shape["_sides"] = rng.uniform(0.5, 1.0, 2)
        shape["_corners"] = int(rng.integers(5, 9))
        shape["_jitter"] = rng.uniform(-0.25, 0.25, 8)
    elif route == "figure_eight":
        shape["laps"] = int(rng.integers(1, 3))
        shape["_lobe"] = rng.uniform(0.6, 1.0)
    elif route == "lawnmower":
        shape["lane_spacing_to_range"] = _draw(rng, "lane_spacing_to_range")
        shape["crosswise"] = bool(rng.random() < 0.5)
    else:
        n = _integer(rng, "tour_waypoints")
        shape["tour_waypoints"] = n
        shape["revisits"] = int(rng.integers(2, n + 1))
        shape["_points"] = rng.random((n, 2))
        shape["_order"] = rng.permutation(n)
    return shape


def _route_points(shape: dict, route: str, side: float, max_range: float) -> np.ndarray:
    """``(W, 2)`` m, the waypoints in ``[0, side]²`` for a drawn shape."""
    if route == "loops":
        if shape["_polygon"]:
            n = shape["_corners"]
            angles = 2 * math.pi * np.arange(n) / n + shape["_jitter"][:n] * (2 * math.pi / n)
            unit = 0.5 + 0.5 * np.column_stack([shape["_sides"][0] * np.cos(angles), shape["_sides"][1] * np.sin(angles)])
        else:
            w, h = shape["_sides"]
            x0, y0 = (1 - w) / 2, (1 - h) / 2
            unit = np.array([(x0, y0), (x0 + w, y0), (x0 + w, y0 + h), (x0, y0 + h)])
        points = np.vstack([unit] * shape["laps"] + [unit[:1]]) * side
    elif route == "figure_eight":
        a = shape["_lobe"] * 0.5  # lobe half-height
        c = (0.5, 0.5)
        # two triangular lobes whose diagonals cross at the centre (driven straight through it)
        lap = [c, (1.0, 0.5 - a), (1.0, 0.5 + a), c, (0.0, 0.5 - a), (0.0, 0.5 + a)]
        points = np.array(lap * shape["laps"] + [c]) * side
    elif route == "lawnmower":
        spacing = shape["lane_spacing_to_range"] * max_range
        lanes = max(2, int(math.floor(side / spacing)) + 1)
        ys = np.linspace(0.0, side, lanes)
        path = []
        for i, y in enumerate(ys):
            xs = (0.0, side) if i % 2 == 0 else (side, 0.0)
            path += [(xs[0], y), (xs[1], y)]
        end = path[-1]
        if end[0] != 0.0:
            path.append((0.0, end[1]))  # back along the far edge to the start's side
        path.append((0.0, 0.0))
        if shape["crosswise"]:
            for i, x in enumerate(ys):
                ys_lane = (0.0, side) if i % 2 == 0 else (side, 0.0)
                path += [(x, ys_lane[0]), (x, ys_lane[1])]
            if path[-1] != (path[-1][0], 0.0):
                path.append((path[-1][0], 0.0))
            path.append((0.0, 0.0))
        points = np.array(path)
    else:
        tour = shape["_points"] * side
        again = tour[shape["_order"][: shape["revisits"]]]
        points = np.vstack([tour, again, tour[:1]])
    return _drop_repeats(points)


def _drop_repeats(points: np.ndarray, min_gap: float = 2.0) -> np.ndarray:
    """``points`` without waypoints within ``min_gap`` m of the previous kept one."""
    kept = [points[0]]
    for p in points[1:]:
        if np.hypot(*(p - kept[-1])) > min_gap:
            kept.append(p)
    return np.array(kept)


def _path_length(points: np.ndarray) -> float:
    return float(np.sum(np.hypot(*np.diff(points, axis=0).T)))


def _turning(points: np.ndarray) -> float:
    """rad, the sum of the heading changes at the waypoints of the polyline."""
    heading = np.arctan2(*np.diff(points, axis=0).T[::-1])
    return float(np.sum(np.abs(np.remainder(np.diff(heading) + math.pi, 2 * math.pi) - math.pi)))


def _distance_to_path(xy: np.ndarray, points: np.ndarray) -> np.ndarray:
    """``(N,)`` m, distance of each point of ``xy (N, 2)`` to the polyline ``points (W, 2)``."""
    a, b = points[:-1], points[1:]
    ab = b - a
    t = np.einsum("nsk,sk->ns", xy[:, None, :] - a[None], ab) / np.maximum(np.einsum("sk,sk->s", ab, ab), 1e-12)
    foot = a[None] + np.clip(t, 0.0, 1.0)[..., None] * ab[None]
    return np.min(np.hypot(*(xy[:, None, :] - foot).transpose(2, 0, 1)), axis=1)


def _point_along(points: np.ndarray, distance: float) -> np.ndarray:
    """The point ``distance`` m along the polyline (clipped to its ends)."""
    seg = np.hypot(*np.diff(points, axis=0).T)
    cum = np.concatenate([[0.0], np.cumsum(seg)])
    i = int(np.clip(np.searchsorted(cum, distance, side="right") - 1, 0, len(seg) - 1))
    t = 0.0 if seg[i] == 0 else min(max((distance - cum[i]) / seg[i], 0.0), 1.0)
    return points[i] + t * (points[i + 1] - points[i])


# --------------------------------------------------------------------------- landmarks


def _layout_params(rng: np.random.Generator, layout: str) -> dict:
    return {
        "grid_jitter": _draw(rng, "grid_jitter") if layout == "grid" else None,
        "cluster_size": _draw(rng, "cluster_size") if layout == "clusters" else None,
        "cluster_spread_to_range": _draw(rng, "cluster_spread_to_range") if layout == "clusters" else None,
        "corridor_band_to_range": _draw(rng, "corridor_band_to_range") if layout == "corridor" else None,
    }


def _landmarks(rng: np.random.Generator, p: dict, side: float, route: np.ndarray) -> np.ndarray:
    """``(M, 2)`` m: the layout's landmarks over the grown square, then the route's clearance
    and the holes removed."""
    r = p["max_range"]
    lo, hi = -_MARGIN * r, side + _MARGIN * r
    area = (hi - lo) ** 2
    density = p["landmark_density"]
    layout = p["layout"]
    if layout in ("uniform", "corridor"):
        xy = rng.uniform(lo, hi, (rng.poisson(density * area), 2))
        if layout == "corridor":
            xy = xy[_distance_to_path(xy, route) <= p["corridor_band_to_range"] * r] if len(xy) else xy
    elif layout == "grid":
        spacing = 1.0 / math.sqrt(density)
        angle, offset = rng.uniform(0, 0.5 * math.pi), rng.uniform(0, spacing, 2)
        n = int(math.ceil(math.sqrt(2) * (hi - lo) / spacing)) + 1
        i, j = np.meshgrid(np.arange(-n, n + 1), np.arange(-n, n + 1))
        lattice = np.column_stack([i.ravel(), j.ravel()]) * spacing + offset
        c, s = math.cos(angle), math.sin(angle)
        xy = lattice @ np.array([[c, s], [-s, c]]) + 0.5 * (lo + hi)
        xy = xy[np.all((xy >= lo) & (xy <= hi), axis=1)]
        xy = xy + rng.normal(0.0, p["grid_jitter"] * spacing, xy.shape)
    else:
        centres = rng.uniform(lo, hi, (max(3, rng.poisson(density * area / p["cluster_size"])), 2))
        sizes = rng.poisson(p["cluster_size"], len(centres))
        spread = p["cluster_spread_to_range"] * r
        xy = np.repeat(centres, sizes, axis=0) + rng.normal(0.0, spread, (int(sizes.sum()), 2))
    if len(xy):
        xy = xy[_distance_to_path(xy, route) > p["clearance"]]
    length = _path_length(route)
    for _ in range(p["holes"]):
        centre = _point_along(route, rng.uniform(0.0, length))
        radius = min(p["hole_radius_to_range"] * r, _HOLE_SHARE * side)
        xy = xy[np.hypot(*(xy - centre).T) > radius] if len(xy) else xy
    return xy.reshape(-1, 2)


# --------------------------------------------------------------------------- the draw


def _footprint(max_range: float, min_range: float, fov: float) -> float:
    """m², the area the sensor sees."""
    return 0.5 * fov * (max_range**2 - min_range**2)


def _parameters(seed: int, max_steps: int, max_landmarks: int) -> tuple[dict, np.ndarray, np.ndarray]:
    """Every drawn value, the route (m) and the landmarks (m) of ``seed`` under the caps."""
    if not isinstance(seed, (int, np.integer)) or seed < 0:
        raise ValueError(f"seed must be a non-negative integer, got {seed!r}")
    if max_steps < MIN_STEPS or max_landmarks < 1:
        raise ValueError(f"max_steps must be at least {MIN_STEPS} and max_landmarks at least 1, "
                         f"got {max_steps} and {max_landmarks}")
    rng = np.random.default_rng(np.random.SeedSequence(int(seed), spawn_key=(WORLD_STREAM,)))
    p: dict = {"seed": int(seed)}
    p["layout"] = LAYOUTS[int(rng.integers(len(LAYOUTS)))]
    p["route"] = ROUTES[int(rng.integers(len(ROUTES)))]
    r = p["max_range"] = _draw(rng, "max_range", log=True)
    p["min_range_fraction"] = _draw(rng, "min_range_fraction")
    p["field_of_view_deg"] = 360.0 if rng.random() < 0.4 else float(rng.uniform(90.0, 270.0))
    p["sigma_range"] = _draw(rng, "sigma_range", log=True)
    p["sigma_bearing_deg"] = _draw(rng, "sigma_bearing_deg", log=True)
    p["p_detect"] = _draw(rng, "p_detect")
    p["clutter_rate"] = 0.0 if rng.random() < 1 / 3 else _draw(rng, "clutter_rate")
    p["detections_per_scan"] = _draw(rng, "detections_per_scan", log=True)
    p["region_to_range"] = _draw(rng, "region_to_range")
    p["step_length"] = _log_uniform(rng, 0.1, 1.0)  # before the caps
    p["dt"] = _draw(rng, "dt")
    p["observe_every"] = _integer(rng, "observe_every")
    p["max_turn_rate_deg"] = _draw(rng, "max_turn_rate_deg")
    p["sigma_v_fraction"] = _draw(rng, "sigma_v_fraction", log=True)
    p["heading_noise_deg"] = _draw(rng, "heading_noise_deg", log=True)
    p["clearance"] = _draw(rng, "clearance")
    p["holes"] = int(rng.choice(3, p=[0.4, 0.4, 0.2]))
    p["hole_radius_to_range"] = _draw(rng, "hole_radius_to_range") if p["holes"] else None
    shape = _route_shape(rng, p["route"])
    p.update({k: v for k, v in shape.items() if not k.startswith("_")})
    p.update(_layout_params(rng, p["layout"]))

    # density from the detections a scan would give in a uniform field, capped by the spacing
    fov = math.radians(p["field_of_view_deg"])
    sigma = max(p["sigma_range"], 0.5 * r * math.radians(p["sigma_bearing_deg"]))
    density = p["detections_per_scan"] / (p["p_detect"] * _footprint(r, p["min_range_fraction"] * r, fov))
    density = min(density, RANGES["landmark_density"][1], 1.0 / (16.0 * sigma**2))

    # caps: landmark count (region, then density), then steps (step, then region)
    low_region = RANGES["region_to_range"][0]

    def grown(side: float) -> float:  # m², the square the landmarks fill
        return (side + 2 * _MARGIN * r) ** 2

    side = p["region_to_range"] * r
    if density * grown(side) > max_landmarks:
        side = max(low_region * r, math.sqrt(max_landmarks / density) - 2 * _MARGIN * r)
        density = min(density, max_landmarks / grown(side))
    # the robot turns on the spot at the corners: at most half the steps, by a faster turn rate
    turning = _turning(_route_points(shape, p["route"], side, r))
    turn_rate = max(math.radians(p["max_turn_rate_deg"]), turning / (0.5 * max_steps * p["dt"]))
    p["max_turn_rate_deg"] = min(math.degrees(turn_rate), RANGES["max_turn_rate_deg"][1])
    turn_steps = turning / (math.radians(p["max_turn_rate_deg"]) * p["dt"])
    drive_steps = max(max_steps - turn_steps, 0.5 * max_steps)
    step_cap = min(RANGES["step_length"][1], 0.25 * r)
    step = p["step_length"]
    for _ in range(20):  # the lawnmower's length is not proportional to the side: iterate
        length = _path_length(_route_points(shape, p["route"], side, r))
        if length / step <= drive_steps:
            break
        step = min(step_cap, length / drive_steps)
        if length / step > drive_steps:
            side = max(low_region * r, side * drive_steps * step / length)
    if length / step + turn_steps < MIN_STEPS:
        step = max(RANGES["step_length"][0], length / max(MIN_STEPS - turn_steps, 1.0))
    while p["observe_every"] > 1 and p["observe_every"] * step > 0.25 * r:
        p["observe_every"] -= 1
    p["region_to_range"] = side / r
    p["step_length"] = step
    p["landmark_density"] = density
    p["detections_per_scan"] = density * p["p_detect"] * _footprint(r, p["min_range_fraction"] * r, fov)
    p["speed"] = step / p["dt"]
    p["sigma_v"] = p["sigma_v_fraction"] * p["speed"]
    p["sigma_omega_deg"] = p["heading_noise_deg"] * math.sqrt(step) / p["dt"]

    route = _route_points(shape, p["route"], side, r)
    landmarks = _landmarks(rng, p, side, route)
    p["landmarks"] = len(landmarks)
    p["steps_estimate"] = round(_path_length(route) / step + turn_steps)
    return p, route, landmarks


def draw_parameters(seed: int, max_steps: int = MAX_STEPS, max_landmarks: int = MAX_LANDMARKS) -> RandomWorldParameters:
    """The parameters of world ``seed`` under the caps (module docstring)."""
    return RandomWorldParameters(**_parameters(seed, max_steps, max_landmarks)[0])


def random_world_config(seed: int, max_steps: int = MAX_STEPS, max_landmarks: int = MAX_LANDMARKS) -> WaypointWorldConfig:
    """The simulator configuration of world ``seed`` (a non-negative integer) under the caps:
    about ``max_steps`` steps at most (at least ``MIN_STEPS``) and ``max_landmarks`` landmarks."""
    p, route, landmarks = _parameters(seed, max_steps, max_landmarks)
    sensor = SensorConfig(
        sigma_range=p["sigma_range"],
        sigma_bearing=math.radians(p["sigma_bearing_deg"]),
        max_range=p["max_range"],
        min_range=p["min_range_fraction"] * p["max_range"],
        field_of_view=min(math.radians(p["field_of_view_deg"]), 2 * math.pi),
        p_detect=p["p_detect"],
        clutter_rate=p["clutter_rate"],
    )
    return WaypointWorldConfig(
        landmarks=[tuple(map(float, xy)) for xy in landmarks],
        route=[tuple(map(float, xy)) for xy in route],
        speed=p["speed"],
        dt=p["dt"],
        max_turn_rate=math.radians(p["max_turn_rate_deg"]),
        observe_every=p["observe_every"],
        sigma_v=p["sigma_v"],
        sigma_omega=math.radians(p["sigma_omega_deg"]),
        sensor=sensor,
    )


def random_world(seed: int, max_steps: int = MAX_STEPS, max_landmarks: int = MAX_LANDMARKS) -> Dataset:
    """World ``seed`` simulated (its noise from the same seed), named ``random-world-<seed>-<layout>-<route>``."""
    p = draw_parameters(seed, max_steps, max_landmarks)
    dataset = simulate(random_world_config(seed, max_steps, max_landmarks), seed)
    return replace(dataset, name=f"random-world-{seed}-{p.layout}-{p.route}")
