"""The simulated laser (submap_slam.datasets.laser_sim): ray casting by hand, noise, dropouts."""

from __future__ import annotations

import math

import numpy as np
import pytest
from pydantic import ValidationError

from submap_slam.datasets.laser_sim import (
    NO_HIT,
    POLE,
    REFLECTOR,
    WALL,
    LaserConfig,
    LaserWorld,
    cast,
    room_world,
    simulate_scan,
    true_walls,
)

EMPTY = np.zeros((0, 3))


def test_beam_angles_follow_the_resolution():
    cfg = LaserConfig(angle_min=0.0, angle_max=math.pi, resolution=math.radians(0.5))
    assert len(cfg.angles) == 361
    assert cfg.angles[-1] == pytest.approx(math.pi)


def test_wall_ranges_by_hand():
    world = LaserWorld(np.array([[[5.0, -10.0], [5.0, 10.0]]]), EMPTY, EMPTY)
    angles = np.radians([-60.0, 0.0, 30.0, 90.0])
    r, kind, row = cast(world, np.zeros(3), angles, 30.0)
    np.testing.assert_allclose(r[:3], 5.0 / np.cos(angles[:3]))
    assert r[3] == 30.0 and kind.tolist() == [WALL, WALL, WALL, NO_HIT] and row.tolist() == [0, 0, 0, -1]
    # from a moved sensor: 3 m away straight ahead
    r, _, _ = cast(world, np.array([2.0, 1.0, 0.0]), np.array([0.0]), 30.0)
    assert r[0] == pytest.approx(3.0)
    r, _, _ = cast(world, np.array([1.0, 3.0, math.pi / 2]), np.array([-math.pi / 2, 0.0]), 30.0)
    assert r[0] == pytest.approx(4.0) and r[1] == 30.0  # the beam to the sensor's right hits it


def test_circles_occlude_walls_and_reflectors_have_intensity():
    world = LaserWorld(np.array([[[8.0, -10.0], [8.0, 10.0]]]), np.array([[4.0, 0.0, 0.5]]), np.array([[3.0, 3.0, 0.1]]))
    angles = np.array([0.0, math.pi / 4, -math.pi / 4])
    r, kind, _ = cast(world, np.zeros(3), angles, 30.0)
    assert r[0] == pytest.approx(3.5) and kind[0] == POLE  # the pole's near side
    assert r[1] == pytest.approx(math.hypot(3, 3) - 0.1) and kind[1] == REFLECTOR
    assert r[2] == pytest.approx(8.0 * math.sqrt(2)) and kind[2] == WALL
    scan = simulate_scan(world, np.zeros(3), LaserConfig(sigma_range=0.0), np.random.default_rng(0))
    assert np.all((scan.intensity > 0) == (scan.hit_kind == REFLECTOR)) and np.any(scan.intensity > 0)


def test_noise_and_dropouts_have_their_stated_sizes():
    world = LaserWorld(np.array([[[5.0, -100.0], [5.0, 100.0]]]), EMPTY, EMPTY)
    cfg = LaserConfig(sigma_range=0.05, dropout=0.2, resolution=math.radians(0.1), angle_min=-0.5, angle_max=0.5)
    rng = np.random.default_rng(3)
    scans = [simulate_scan(world, np.zeros(3), cfg, rng) for _ in range(20)]
    dropped = np.mean([np.mean(s.hit_kind == NO_HIT) for s in scans])
    assert dropped == pytest.approx(0.2, abs=0.02)  # 20 × 573 beams: σ of the mean 0.004
    errors = np.concatenate([s.ranges[s.hit_kind == WALL] - 5.0 / np.cos(s.angles[s.hit_kind == WALL]) for s in scans])
    assert np.std(errors) == pytest.approx(0.05, rel=0.05)
    assert np.all(np.concatenate([s.ranges[s.hit_kind == NO_HIT] for s in scans]) == cfg.max_range)


def test_room_world_is_reproducible_and_its_walls_are_seen():
    a, b = room_world(np.random.default_rng(5)), room_world(np.random.default_rng(5))
    np.testing.assert_array_equal(a.walls, b.walls)
    assert a.walls.shape == (4 + 4 * 4, 2, 2) and a.poles.shape == (8, 3) and a.reflectors.shape == (6, 3)
    scan = simulate_scan(a, np.zeros(3), LaserConfig(angle_min=-math.pi, angle_max=math.pi - 1e-9), np.random.default_rng(0))
    rows, rho, _ = true_walls(scan, a, 8)
    assert set(range(4)) <= set(rows.tolist())  # all four room walls from the centre
    # the room's walls are 10 m from the origin in the sensor frame at pose 0
    np.testing.assert_allclose(rho[np.isin(rows, range(4))], 10.0)


def test_bad_worlds_and_configs_are_refused():
    with pytest.raises(ValueError, match="poles: every radius"):
        LaserWorld(np.zeros((0, 2, 2)), np.array([[1.0, 1.0, 0.0]]), EMPTY)
    with pytest.raises(ValueError, match="walls must be finite"):
        LaserWorld(np.array([[[0.0, np.nan], [1.0, 1.0]]]), EMPTY, EMPTY)
    with pytest.raises(ValidationError, match="dropout"):
        LaserConfig(dropout=1.0)
