"""Run an estimator over a dataset and collect what it produced in a :class:`Result`.

The runner is the only place where the steps and the truth meet: it hands the estimator the
steps (with landmark ids hidden unless the estimator is in known-association mode), times
every step, and afterwards relates the estimator's landmark labels to the true ids for the
metrics. Nothing flows back into the estimator. It also runs the divergence guard on the
estimator's own statistics (:mod:`submap_slam.evaluation.health`: no truth), keeps its verdict
in ``diagnostics["health"]`` and warns when it flags the run. Scoring the result is
:func:`submap_slam.evaluation.evaluate`.
"""

from __future__ import annotations

import time
import warnings
from collections import Counter
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from pydantic import BaseModel
from threadpoolctl import threadpool_limits
from tqdm import tqdm

from .association import ASSOCIATORS
from .estimators import Estimator, EstimatorSetup, LandmarkMap, make_estimator
from .evaluation.health import check_health
from .stream import UNKNOWN_ID, Dataset

__all__ = ["Result", "run"]


@dataclass
class Result:
    """Everything one run produced; consumed by metrics, writers and plots.

    Attributes:
        method: registry name of the estimator.
        association: its association mode (``None`` if it has no choice).
        dataset: dataset name.
        config: the estimator's resolved configuration (JSON-able).
        times: ``(K + 1,)`` s, time of every pose.
        poses: ``(K + 1, 3)`` estimated poses, world frame.
        pose_covs: ``(K + 1, 3, 3)``.
        landmarks: the estimated map (world frame).
        landmark_truth_ids: ``(M,)`` the true id of each estimated landmark (the majority id of
            the detections it was given), ``UNKNOWN_ID`` where there is no truth or it came from clutter.
        step_times: ``(K,)`` s, wall time of each ``process`` call.
        finalize_time: s, wall time of ``finalize``.
        diagnostics: the estimator's diagnostics, and ``health``: the divergence guard's
            verdict (:meth:`~submap_slam.evaluation.health.Health.as_dict`).
        observation_labels: ``(N,)`` label given to every detection (``-1``: not used), in stream order.
        observation_ids: ``(N,)`` the true id of every detection, in stream order (for association metrics).
    """

    method: str
    association: str | None
    dataset: str
    config: dict[str, Any]
    times: np.ndarray
    poses: np.ndarray
    pose_covs: np.ndarray
    landmarks: LandmarkMap
    landmark_truth_ids: np.ndarray
    step_times: np.ndarray
    finalize_time: float
    diagnostics: dict[str, Any] = field(default_factory=dict)
    observation_labels: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    observation_ids: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))

    @property
    def total_time(self) -> float:
        return float(self.step_times.sum() + self.finalize_time)


def run(
    method: str | Estimator,
    dataset: Dataset,
    config: BaseModel | dict | None = None,
    progress: bool = False,
    blas_threads: int | None = 1,
) -> Result:
    """Feed ``dataset`` to an estimator step by step and collect a :class:`Result`.

    Args:
        method: a registry name (built with ``config``) or an estimator already built.
        dataset: the steps, the models and (optionally) the truth.
        config: estimator configuration when ``method`` is a name.
        progress: show a progress bar.
        blas_threads: BLAS threads during the run (``None``: the library's default). One is the
            default: a filter step is many small dense operations, and multi-threaded BLAS on
            them is slower, by 20× measured on a busy 2-core machine.

    Raises:
        ValueError: the estimator associates by landmark id (known association, or a method
            that has no other) but the dataset has detections and none of them has an id
            (raw Victoria Park): it would map nothing. The message names the alternatives.

    Warns:
        RuntimeWarning: the divergence guard flags the run (:mod:`submap_slam.evaluation.health`):
            what looks wrong and what to try, in one line.
    """
    with threadpool_limits(limits=blas_threads, user_api="blas"):
        return _run(method, dataset, config, progress)


def _run(method, dataset, config, progress) -> Result:
    estimator = method if isinstance(method, Estimator) else make_estimator(method, EstimatorSetup.from_dataset(dataset), config)
    show_ids = estimator.sees_landmark_ids
    if show_ids:
        _require_landmark_ids(estimator, dataset)
    step_times = np.empty(len(dataset.steps))
    labels, ids = [], []
    bar = tqdm(total=len(dataset.steps), desc=f"{estimator.name} on {dataset.name}", unit="step",
               disable=not progress, leave=False)
    for k, step in enumerate(dataset.steps):
        fed = step if show_ids else step.without_ids()
        t0 = time.perf_counter()
        labels.append(estimator.process(fed))
        step_times[k] = time.perf_counter() - t0
        ids.append(step.observations.landmark_id)
        bar.update()
    bar.set_postfix_str("finalising")
    t0 = time.perf_counter()
    estimator.finalize()
    finalize_time = time.perf_counter() - t0
    bar.close()
    poses, covs = estimator.trajectory()
    landmark_map = estimator.landmark_map()
    observation_labels = estimator.final_labels(np.concatenate(labels) if labels else np.zeros(0, dtype=np.int64))
    observation_ids = np.concatenate(ids) if ids else np.zeros(0, dtype=np.int64)
    diagnostics = estimator.diagnostics()
    health = check_health(diagnostics, landmark_map.labels, landmark_map.xy, landmark_map.cov, estimator.association_mode)
    diagnostics["health"] = health.as_dict(estimator.name, estimator.association_mode)
    if health.flagged:
        warnings.warn(f"{estimator.name} on {dataset.name}: {diagnostics['health']['message']}", RuntimeWarning,
                      stacklevel=3)
    return Result(
        method=estimator.name,
        association=estimator.association_mode,
        dataset=dataset.name,
        config=estimator.config.model_dump(mode="json"),
        times=dataset.times,
        poses=poses,
        pose_covs=covs,
        landmarks=landmark_map,
        landmark_truth_ids=_majority_ids(landmark_map.labels, observation_labels, observation_ids),
        step_times=step_times,
        finalize_time=finalize_time,
        diagnostics=diagnostics,
        observation_labels=observation_labels,
        observation_ids=observation_ids,
    )


def _require_landmark_ids(estimator: Estimator, dataset: Dataset) -> None:
    """Raise when ``dataset`` has detections but none with a landmark id (see :func:`run`)."""
    steps = [s for s in dataset.steps if len(s.observations)]
    if not steps or any(np.any(s.observations.landmark_id >= 0) for s in steps):
        return
    others = [mode for mode in ASSOCIATORS if mode != "known"]
    choices = f"{', '.join(others[:-1])} or {others[-1]}"
    if estimator.association_path is not None:
        problem, fix = "known association cannot work", f"use association {choices} (--association {others[0]})"
    else:
        problem, fix = f"{estimator.name} associates by id only", f"use ekf or submap with association {choices}"
    raise ValueError(f"dataset {dataset.name!r} has no landmark ids: {problem}; {fix}")


def _majority_ids(map_labels: np.ndarray, obs_labels: np.ndarray, obs_ids: np.ndarray) -> np.ndarray:
    """For each map label, the most frequent true id among the detections given that label."""
    used = obs_labels >= 0
    votes: dict[int, Counter] = {}
    for label, true_id in zip(obs_labels[used].tolist(), obs_ids[used].tolist()):
        votes.setdefault(label, Counter())[true_id] += 1
    return np.array(
        [votes[lb].most_common(1)[0][0] if lb in votes else UNKNOWN_ID for lb in map_labels.tolist()],
        dtype=np.int64,
    )
