"""The estimator contract, checked for every registered method.

A method gets all of this by registering: it runs on a small world in known association and,
where its configuration offers another mode, in nearest-neighbour association; its result has
the documented shapes and dtypes and symmetric positive semi-definite covariances; the truth
never reaches it (ids hidden unless it is in known mode); the same input gives the same result;
``current_pose`` is usable during the run; a NaN detection is rejected and counted.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from submap_slam.datasets import ToolboxWorldConfig, simulate
from submap_slam.estimators import ESTIMATORS, EstimatorSetup, estimator_class, make_estimator
from submap_slam.runner import run
from submap_slam.stream import UNKNOWN_ID, Dataset

METHODS = sorted(ESTIMATORS)


def _config(name: str, mode: str) -> dict:
    """The method's default configuration with association ``mode`` at its ``association_path``."""
    path = estimator_class(name).association_path
    if path is None:
        assert mode == "known", f"{name} has no association choice"
        return {}
    config: dict = {}
    node = config
    for key in path[:-1]:
        node = node.setdefault(key, {})
    node[path[-1]] = {"mode": mode}
    return config


CASES = [(m, "known") for m in METHODS] + [(m, "nn") for m in METHODS if estimator_class(m).association_path]


@pytest.fixture(scope="module")
def world() -> Dataset:
    """One pass of the toolbox loop, observations every 0.2 s: ~1000 steps, 31 landmarks."""
    return simulate(ToolboxWorldConfig(dt=0.1, observe_every=2), seed=1)


@pytest.fixture(scope="module")
def results(world):
    cache = {}

    def get(name, mode):
        if (name, mode) not in cache:
            cache[name, mode] = run(name, world, _config(name, mode))
        return cache[name, mode]

    return get


def _assert_psd(covs: np.ndarray, what: str) -> None:
    assert np.all(np.isfinite(covs)), f"{what}: non-finite covariance"
    np.testing.assert_allclose(covs, np.swapaxes(covs, -1, -2), atol=1e-9, err_msg=f"{what}: not symmetric")
    eig = np.linalg.eigvalsh(0.5 * (covs + np.swapaxes(covs, -1, -2)))
    scale = np.maximum(1.0, np.abs(eig).max(axis=-1, keepdims=True))
    assert np.all(eig >= -1e-9 * scale), f"{what}: not positive semi-definite (min eigenvalue {eig.min():.3g})"


@pytest.mark.parametrize("name,mode", CASES)
def test_result_shapes_dtypes_and_covariances(name, mode, world, results):
    r = results(name, mode)
    K = len(world.steps)
    assert r.method == name
    assert r.poses.shape == (K + 1, 3) and r.poses.dtype == np.float64
    assert r.pose_covs.shape == (K + 1, 3, 3)
    assert r.times.shape == (K + 1,)
    assert r.step_times.shape == (K,) and np.all(r.step_times >= 0)
    assert np.all(np.isfinite(r.poses))
    _assert_psd(r.pose_covs[1:], f"{name}/{mode} pose covariances")
    m = r.landmarks
    M = len(m)
    assert m.labels.shape == (M,) and np.issubdtype(m.labels.dtype, np.integer)
    assert len(np.unique(m.labels)) == M, "landmark labels repeat"
    assert m.xy.shape == (M, 2) and m.cov.shape == (M, 2, 2)
    if M:
        _assert_psd(m.cov, f"{name}/{mode} landmark covariances")
    assert r.observation_labels.shape == (world.num_observations,)
    assert np.issubdtype(r.observation_labels.dtype, np.integer)
    assert r.landmark_truth_ids.shape == (M,)


@pytest.mark.parametrize("name,mode", CASES)
def test_the_estimate_is_of_this_world(name, mode, world, results):
    """Not a bound on accuracy (other tests have those): the estimate is of this world — the
    path within a few metres of the truth, and every mapped landmark near a true one."""
    r = results(name, mode)
    err = np.hypot(*(r.poses[:, :2] - world.truth.poses[:, :2]).T)
    if name == "odometry":  # dead reckoning drifts, but not without bound on one lap
        assert err.max() < 50.0
    else:
        assert err.max() < 10.0, f"{name}/{mode}: pose error up to {err.max():.1f} m"
        assert len(r.landmarks) >= 0.8 * len(world.truth.landmarks)
        truth = world.truth.landmarks
        d = np.linalg.norm(r.landmarks.xy[:, None, :] - truth[None, :, :], axis=2).min(axis=1)
        assert np.median(d) < 2.0


@pytest.mark.parametrize("name,mode", CASES)
def test_ids_reach_the_estimator_only_in_known_mode(name, mode, world):
    estimator = make_estimator(name, EstimatorSetup.from_dataset(world), _config(name, mode))
    seen = []
    original = estimator.process

    def recording(step):
        seen.append(step.observations.landmark_id.copy())
        return original(step)

    estimator.process = recording
    run(estimator, world)
    seen_ids = np.concatenate(seen)
    true_ids = np.concatenate([s.observations.landmark_id for s in world.steps])
    assert np.any(true_ids != UNKNOWN_ID)
    if mode == "known" and name != "odometry":  # dead reckoning reads no detection
        assert estimator.sees_landmark_ids
        np.testing.assert_array_equal(seen_ids, true_ids)
    else:
        assert not estimator.sees_landmark_ids
        assert np.all(seen_ids == UNKNOWN_ID), f"{name}/{mode} was shown landmark ids"


def test_the_setup_carries_no_truth():
    fields = {f.name for f in dataclasses.fields(EstimatorSetup)}
    assert fields == {"motion", "sensor", "initial_pose", "initial_cov"}


@pytest.mark.parametrize("name,mode", CASES)
def test_same_input_gives_the_same_result(name, mode, world, results):
    first = results(name, mode)
    again = run(name, world, _config(name, mode))
    np.testing.assert_array_equal(first.poses, again.poses)
    np.testing.assert_array_equal(first.landmarks.labels, again.landmarks.labels)
    np.testing.assert_array_equal(first.landmarks.xy, again.landmarks.xy)
    np.testing.assert_array_equal(first.observation_labels, again.observation_labels)


@pytest.mark.parametrize("name,mode", CASES)
def test_current_pose_during_the_run(name, mode, world):
    estimator = make_estimator(name, EstimatorSetup.from_dataset(world), _config(name, mode))
    truth = world.truth.poses
    for k, step in enumerate(world.steps):
        fed = step if mode == "known" else step.without_ids()
        estimator.process(fed)
        if k % 97 == 0 or k == len(world.steps) - 1:
            pose, cov = estimator.current_pose()
            assert pose.shape == (3,) and cov.shape == (3, 3)
            _assert_psd(cov[None], f"{name}/{mode} current_pose covariance at step {k}")
            error = np.hypot(*(pose[:2] - truth[k + 1, :2]))
            sigma = np.sqrt(np.trace(cov[:2, :2]))
            if estimator_class(name).calibrated_covariance:
                assert error <= 0.5 + 6.0 * sigma, f"{name}/{mode} step {k}: {error:.2f} m off, σ {sigma:.2f} m"
            else:  # a particle spread: no σ bound; still this world's pose (a 100 m × 60 m loop)
                assert error <= 2.0, f"{name}/{mode} step {k}: {error:.2f} m off"


def _edit_first_detection(world: Dataset, nan: bool) -> tuple[Dataset, int]:
    """``world`` with the first detection of the 10th scan given a NaN range (``nan``) or
    deleted; the detection's index in stream order."""
    scans = [k for k, s in enumerate(world.steps) if len(s.observations)]
    k = scans[9]
    obs = world.steps[k].observations
    if nan:
        edited = dataclasses.replace(obs, range=np.where(np.arange(len(obs)) == 0, np.nan, obs.range))
    else:
        edited = dataclasses.replace(obs, **{f.name: getattr(obs, f.name)[1:] for f in dataclasses.fields(obs)
                                             if getattr(obs, f.name) is not None})
    steps = list(world.steps)
    steps[k] = dataclasses.replace(steps[k], observations=edited)
    index = sum(len(s.observations) for s in world.steps[:k])
    return dataclasses.replace(world, steps=steps), index


@pytest.mark.parametrize("name,mode", CASES)
def test_a_nan_detection_is_rejected_and_counted(name, mode, world):
    """A NaN detection is dropped before it touches anything: the run equals the run without it."""
    bad_world, index = _edit_first_detection(world, nan=True)
    r = run(name, bad_world, _config(name, mode))
    assert r.diagnostics["invalid_observations"] == 1
    assert r.observation_labels[index] == -1
    assert np.all(np.isfinite(r.poses))
    without, _ = _edit_first_detection(world, nan=False)
    clean = run(name, without, _config(name, mode))
    np.testing.assert_allclose(r.poses, clean.poses, rtol=0, atol=1e-9)
    np.testing.assert_allclose(r.landmarks.xy, clean.landmarks.xy, rtol=0, atol=1e-9)
