"""When a submap is closed: each bound of the closing policy on hand-made streams, and its defaults."""

import math

import numpy as np
import pytest

from submap_slam import evaluate, run
from submap_slam.datasets import CorridorWorldConfig, simulate
from submap_slam.estimators import EstimatorSetup, make_estimator
from submap_slam.models import OdometryModel, RangeBearingSensor
from submap_slam.stream import Dataset, Step
from submap_slam.estimators.submap.record import ClosingPolicy

ONLY = {"max_landmarks": None, "max_heading_sigma": None, "max_distance_ranges": None}
"""Every default bound off: a test sets the one it is about."""


def _straight_run(steps: int, forward: float, heading_sigma: float, max_range: float) -> Dataset:
    """Relative-pose odometry straight ahead, ``forward`` m a step, heading noise ``heading_sigma``
    rad a step, nothing in view."""
    cov = np.diag([1e-4, 1e-4, heading_sigma**2])
    run_steps = [Step(time=k + 1.0, dt=1.0, control=np.array([forward, 0.0, 0.0]), control_cov=cov) for k in range(steps)]
    return Dataset("straight", OdometryModel(), RangeBearingSensor(max_range=max_range), np.zeros(3), run_steps)


def _submaps(dataset: Dataset, closing: dict):
    estimator = make_estimator("submap", EstimatorSetup.from_dataset(dataset),
                               {"local": {"association": {"mode": "known"}}, "closing": {**ONLY, **closing}})
    for step in dataset.steps:
        estimator.process(step)
    estimator.finalize()
    return estimator.submaps


def test_the_heading_bound_closes_at_the_step_where_the_heading_sigma_crosses_it():
    """Without detections the heading variance in the base frame adds up exactly, ``k σ²`` after
    ``k`` steps (the heading row of the motion Jacobian is ``[0, 0, 1]``), so a bound ``b``
    closes every submap after ``⌈(b/σ)²⌉`` steps: 34 for σ = 0.5°, b = 2.9°."""
    sigma, bound = math.radians(0.5), math.radians(2.9)
    submaps = _submaps(_straight_run(100, 1.0, sigma, 30.0), {"max_heading_sigma": bound})
    assert [len(s.poses) - 1 for s in submaps] == [34, 34, 32]  # the rest closed by finalize
    for s in submaps[:2]:
        heading_sd = np.sqrt(s.pose_covs[:, 2, 2])
        np.testing.assert_allclose(heading_sd, sigma * np.sqrt(np.arange(35)), rtol=1e-9)
        assert heading_sd[-2] < bound <= heading_sd[-1]


def test_the_distance_bound_is_in_units_of_the_sensor_range():
    """1.4 ranges at 0.5 m a step: 5.6 m, 12 steps, with a 4 m sensor; 11.2 m, 23 steps, with an 8 m one."""
    for max_range, length in ((4.0, 12), (8.0, 23)):
        submaps = _submaps(_straight_run(50, 0.5, 1e-4, max_range), {"max_distance_ranges": 1.4})
        assert [len(s.poses) - 1 for s in submaps[:-1]] == [length] * (50 // length)


@pytest.mark.parametrize("field, value, below, at", [
    ("max_landmarks", 30, {"landmarks": 29}, {"landmarks": 30}),
    ("max_heading_sigma", 0.05, {"heading_sigma": 0.0499}, {"heading_sigma": 0.05}),
    ("max_distance_ranges", 2.0, {"distance": 19.9}, {"distance": 20.0}),  # sensor_range 10 m
    ("max_steps", 250, {"steps": 249}, {"steps": 250}),
    ("max_distance", 15.0, {"distance": 14.9}, {"distance": 15.0}),
])
def test_each_bound_closes_from_its_value_on(field, value, below, at):
    policy = ClosingPolicy(**{**ONLY, field: value})
    state = {"landmarks": 0, "steps": 1, "distance": 0.0, "heading_sigma": 0.0, "sensor_range": 10.0}
    assert not policy.should_close(**{**state, **below})
    assert policy.should_close(**{**state, **at})


def test_a_policy_without_any_bound_is_refused():
    with pytest.raises(ValueError, match="set at least one of max_landmarks, max_heading_sigma"):
        ClosingPolicy(**ONLY)


def test_the_default_heading_bound_keeps_the_dropped_second_order_term_small():
    """A heading error δ moves a point at lever arm ρ by ρ (sin δ, 1 − cos δ); a submap's Gaussian
    keeps ρ (δ, 0). The part it drops is about δ/2 of what it keeps: 2.6 % at the default bound
    (3°), 5.2 % at twice it."""
    bound = ClosingPolicy().max_heading_sigma
    for k, share in ((1, 0.026), (2, 0.052)):
        delta = k * bound
        exact = np.array([np.sin(delta), 1.0 - np.cos(delta)])
        dropped = np.hypot(*(exact - [delta, 0.0])) / delta
        assert dropped == pytest.approx(share, abs=0.001)


def test_a_small_world_with_few_landmarks_gets_several_submaps_at_the_batch_optimum():
    """MRCLAM-like: 16 landmarks in an 8 m × 6 m arena, all within the 10 m sensor range. They
    never fill a 30-landmark submap, so closing on landmarks alone makes the whole run one
    submap; the distance and heading bounds cut it, and fusing the pieces loses nothing."""
    world = CorridorWorldConfig(length=8.0, width=6.0, band=2.5, clearance=0.5, landmark_density=0.25, loops=2,
                                speed=0.3, dt=0.2, sigma_omega=math.radians(3.0))
    dataset = simulate(world, seed=0)
    assert len(dataset.truth.landmark_ids) < ClosingPolicy().max_landmarks
    known = {"local": {"association": {"mode": "known"}}}
    landmarks_only = run("submap", dataset, {**known, "closing": {**ONLY, "max_landmarks": 30}})
    default = run("submap", dataset, known)
    assert landmarks_only.diagnostics["submaps"] == 1
    path = sum(np.hypot(*(b - a)[:2]) for a, b in zip(dataset.truth.poses, dataset.truth.poses[1:]))
    assert default.diagnostics["submaps"] >= math.floor(path / dataset.sensor.max_range) >= 4
    batch = evaluate(run("batch", dataset), dataset)
    assert evaluate(default, dataset)["ate"] <= 1.05 * batch["ate"]


def test_the_landmark_bound_counts_confirmed_landmarks_only():
    """Twelve landmarks in view from a robot standing still, ids withheld, confirmed on their third
    sighting (``confirm_after = 3``), bound 10: the first submap closes at step 3, when they are
    confirmed, with all twelve — not at step 1, when twelve provisional ones would already reach
    the bound and be dropped unconfirmed."""
    from submap_slam.stream import Observations

    angles = np.linspace(-np.pi, np.pi, 12, endpoint=False)
    ranges = 5.0 + np.arange(12) % 3
    obs = Observations(ranges, angles, np.full(12, -1))
    cov = np.diag([1e-6, 1e-6, 1e-8])
    steps = [Step(time=k + 1.0, dt=1.0, control=np.zeros(3), observations=obs, control_cov=cov) for k in range(7)]
    dataset = Dataset("still", OdometryModel(), RangeBearingSensor(max_range=30.0), np.zeros(3), steps)
    estimator = make_estimator("submap", EstimatorSetup.from_dataset(dataset),
                               {"local": {"association": {"mode": "nn", "confirm_after": 3}},
                                "closing": {**ONLY, "max_landmarks": 10}})
    for step in dataset.steps:
        estimator.process(step)
    first = estimator.submaps[0]
    assert len(first.poses) - 1 == 3
    assert len(first.labels) == 12
