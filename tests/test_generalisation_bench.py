"""Random worlds (submap_slam/datasets/random_worlds.py), the waypoint world they are simulated
with, and the helpers of benchmarks/generalisation.py (scoring, summary, batch cache)."""

import importlib
import math
import sys
from pathlib import Path

import numpy as np
import pytest

from submap_slam.datasets.random_worlds import (LAYOUTS, MAX_LANDMARKS, RANGES, ROUTES, draw_parameters,
                                                random_world, random_world_config)
from submap_slam.datasets.simulator import SensorConfig, WaypointWorldConfig, simulate
from submap_slam.evaluation import evaluate
from submap_slam.runner import run

BENCHMARKS = Path(__file__).resolve().parents[1] / "benchmarks"
SEEDS = range(40)
SMALL = {"max_steps": 400, "max_landmarks": 100}  # worlds cheap enough for a test run


@pytest.fixture(scope="module")
def bench():
    sys.path.insert(0, str(BENCHMARKS))
    try:
        yield importlib.import_module("generalisation")
    finally:
        sys.path.remove(str(BENCHMARKS))


@pytest.fixture(scope="module")
def drawn():
    return [draw_parameters(seed) for seed in SEEDS]


# --------------------------------------------------------------------------- the waypoint world


def test_waypoint_world_drives_through_every_waypoint_in_order():
    route = [(0.0, 0.0), (20.0, 0.0), (20.0, 10.0), (0.0, 10.0), (0.0, 0.0)]
    config = WaypointWorldConfig(landmarks=[(5.0, 5.0), (15.0, 5.0), (10.0, -3.0)], route=route,
                                 sensor=SensorConfig(max_range=12.0))
    dataset = simulate(config, seed=4)
    xy = dataset.truth.poses[:, :2]
    after = 1
    for w in route[1:]:  # each waypoint is reached (within its radius, cut a little) after the previous one
        near = np.flatnonzero(np.hypot(*(xy[after:] - w).T) < config.waypoint_radius + 0.3)
        assert len(near), w
        after += int(near[0]) + 1
    assert np.hypot(*(xy[-1] - route[-1])) < config.waypoint_radius  # the run ends at the last waypoint
    assert np.array_equal(dataset.truth.landmark_ids, [0, 1, 2])
    assert np.allclose(dataset.truth.landmarks, config.landmarks)
    ids = np.concatenate([s.observations.landmark_id for s in dataset.steps])
    assert set(ids.tolist()) == {0, 1, 2}  # all three are within 12 m of the route


def test_waypoint_world_rejects_an_open_route_that_would_be_cycled():
    with pytest.raises(ValueError, match="must end at its first waypoint"):
        WaypointWorldConfig(landmarks=[(1.0, 1.0)], route=[(0.0, 0.0), (10.0, 0.0)], n_steps=50)
    with pytest.raises(ValueError, match="waypoints 0 and 1"):
        WaypointWorldConfig(landmarks=[(1.0, 1.0)], route=[(0.0, 0.0), (0.5, 0.0)])


# --------------------------------------------------------------------------- random worlds


def test_same_seed_same_world_other_seed_other_world():
    a, b = random_world_config(3, **SMALL), random_world_config(3, **SMALL)
    assert a == b
    other = random_world_config(4, **SMALL)
    assert other.landmarks != a.landmarks and other.sensor != a.sensor
    d1, d2 = random_world(3, **SMALL), random_world(3, **SMALL)
    assert np.array_equal(d1.truth.poses, d2.truth.poses)
    assert np.array_equal(np.concatenate([s.control for s in d1.steps]), np.concatenate([s.control for s in d2.steps]))
    assert d1.name == d2.name == f"random-world-3-{draw_parameters(3, **SMALL).layout}-{draw_parameters(3, **SMALL).route}"


def test_every_drawn_parameter_lies_in_its_stated_range(drawn):
    for p in drawn:
        values = p.model_dump()
        for name, (low, high) in RANGES.items():
            value = values[name]
            if value is None:  # a layout's or route's own parameter, unused here
                continue
            assert low - 1e-9 <= value <= high + 1e-9, (p.seed, name, value)
        assert p.step_length <= min(2.0, 0.25 * p.max_range) + 1e-9
        assert p.observe_every == 1 or p.observe_every * p.step_length <= 0.25 * p.max_range + 1e-9
        assert p.field_of_view_deg == 360.0 or p.field_of_view_deg <= 270.0
        sigma = max(p.sigma_range, 0.5 * p.max_range * math.radians(p.sigma_bearing_deg))
        assert p.landmark_density <= 1.0 / (16 * sigma**2) + 1e-12
        assert math.isclose(p.speed, p.step_length / p.dt)
        assert math.isclose(p.sigma_v, p.sigma_v_fraction * p.speed)


def test_the_draws_cover_every_layout_and_route_and_are_wider_than_the_fixed_worlds(drawn):
    assert {p.layout for p in drawn} == set(LAYOUTS)
    assert {p.route for p in drawn} == set(ROUTES)
    assert any(p.field_of_view_deg < 180 for p in drawn) and any(p.field_of_view_deg == 360 for p in drawn)
    assert max(p.max_range for p in drawn) > 30 and min(p.max_range for p in drawn) < 8
    assert max(p.clutter_rate for p in drawn) > 3 and any(p.clutter_rate == 0 for p in drawn)
    assert min(p.p_detect for p in drawn) < 0.6
    assert max(p.heading_noise_deg for p in drawn) > 0.45  # the aliased world's odometry: 2°/s at 2 m/s, 0.1 s
    assert any(p.holes for p in drawn)


def test_configs_match_the_parameters_and_never_kidnap():
    for seed in (0, 5, 11):
        p, config = draw_parameters(seed), random_world_config(seed)
        assert config.kidnap_at_step is None
        assert len(config.landmarks) == p.landmarks <= 2 * MAX_LANDMARKS
        assert config.sensor.max_range == p.max_range and config.sensor.p_detect == p.p_detect
        assert config.sensor.field_of_view == pytest.approx(math.radians(p.field_of_view_deg))
        assert config.observe_every == p.observe_every


def test_no_landmark_within_the_clearance_of_the_route():
    for seed in (2, 7, 13):
        p, config = draw_parameters(seed), random_world_config(seed)
        route = np.array(config.route)
        # the route polyline, sampled every 5 cm
        samples = np.concatenate([a + np.linspace(0, 1, max(2, int(np.hypot(*(b - a)) / 0.05)))[:, None] * (b - a)
                                  for a, b in zip(route[:-1], route[1:])])
        landmarks = np.array(config.landmarks)
        nearest = np.min(np.hypot(*(landmarks[:, None, :] - samples[None]).transpose(2, 0, 1)), axis=1)
        assert nearest.min() > p.clearance - 0.05, seed


def test_caps_bound_steps_and_landmarks():
    for seed in (5, 6, 13):  # worlds whose default caps bind (about 3000 steps, 200-300 landmarks)
        p = draw_parameters(seed, **SMALL)
        assert p.steps_estimate <= SMALL["max_steps"] * 1.01
        dataset = random_world(seed, **SMALL)
        assert len(dataset.steps) <= SMALL["max_steps"] * 1.5  # the controller slows before corners


def test_known_id_batch_beats_dead_reckoning_on_random_worlds():
    for seed in (2, 3, 9):
        dataset = random_world(seed, **SMALL)
        batch = evaluate(run("batch", dataset), dataset)["ate"]
        odometry = evaluate(run("odometry", dataset), dataset)["ate"]
        assert batch < 0.5 * odometry, (seed, batch, odometry)
        p = draw_parameters(seed, **SMALL)
        assert batch < 0.1 * p.max_range, (seed, batch)


# --------------------------------------------------------------------------- benchmarks/generalisation.py


def test_measure_scores_a_world_and_caches_the_batch(bench, tmp_path):
    world = {"source": "world", "seed": 3, **SMALL}
    spec = {**world, "method": "batch", "config": {}, "cache_dir": str(tmp_path / "cache"),
            "poses_out": str(tmp_path / "b.npy")}
    first = bench.measure(spec)
    again = bench.measure({**spec, "poses_out": str(tmp_path / "b2.npy")})
    assert first["status"] == "ok" and not first.get("cached") and again["cached"]
    assert again["ate"] == first["ate"] and np.array_equal(np.load(tmp_path / "b.npy"), np.load(tmp_path / "b2.npy"))
    assert first["precision"] == 1.0 and first["recall"] == 1.0  # known ids
    nn = bench.measure({**world, "method": "submap", "config": {"local": {"association": {"mode": "nn"}}},
                        "poses_out": str(tmp_path / "s.npy")})
    assert nn["status"] == "ok" and 0 < nn["precision"] <= 1 and 0 < nn["recall"] <= 1
    assert nn["kidnaps_detected"] >= 0 and nn["loop_closures"] >= 0
    assert nn["map_per_true"] > 0 and nn["true_landmarks_seen"] <= nn["true_landmarks"]


def test_dataset_digest_sees_a_changed_detection(bench):
    a, b = random_world(2, **SMALL), random_world(2, **SMALL)
    assert bench.dataset_digest(a) == bench.dataset_digest(b)
    k = next(k for k, s in enumerate(b.steps) if len(s.observations))
    b.steps[k].observations.range[0] += 0.01
    assert bench.dataset_digest(a) != bench.dataset_digest(b)


def _row(dataset, method, ratio=None, status="ok", kidnaps=None):
    return {"dataset": dataset, "kind": "world", "method": method, "status": status, "ratio": ratio,
            "kidnaps_detected": kidnaps, "total_time": 1.0}


def test_world_summary_counts_failures_as_worst_and_false_kidnaps(bench):
    rows = [_row("world0", "submap/nn", 1.0, kidnaps=0), _row("world1", "submap/nn", 1.2, kidnaps=2),
            _row("world2", "submap/nn", 1.6, kidnaps=0), _row("world3", "submap/nn", status="killed after 300 s"),
            _row("world0", "ekf/nn", 1.05), _row("world1", "ekf/nn", 1.08)]
    summary = {s["method"]: s for s in bench.summarise_worlds(rows)}
    nn = summary["submap/nn"]
    assert nn["median_ratio"] == pytest.approx(1.2) and nn["worst_ok_ratio"] == pytest.approx(1.6)
    assert math.isinf(nn["worst_ratio"]) and nn["failed"] == 1
    assert nn["over_1_1"] == 3 and nn["over_1_5"] == 2 and nn["false_kidnap_worlds"] == 1
    assert summary["ekf/nn"]["false_kidnap_worlds"] is None  # the EKF has no kidnap detection
    lines = dict(line.split(":", 1) for line in bench.done_when(list(summary.values())))
    assert "**not met**" in lines["`submap/nn`"] and "**met**" in lines["`ekf/nn`"]
