"""Run multi-robot SLAM on a :class:`~submap_slam.multirobot.MultiRobotDataset`, score and write it.

:func:`run_multirobot` feeds every robot's steps to a
:class:`~submap_slam.estimators.multirobot.MultiRobotEstimator` in time order (robots in index
order within one instant; ids hidden unless in known mode), then the robot-to-robot detections
of that instant, and collects a :class:`MultiRobotResult`: one trajectory per robot and one
map, all in the first robot's frame (the first robot starts at its dataset's start, so that
frame is the truth's world frame). :func:`evaluate_multirobot` scores it per robot and merged;
:func:`write_multirobot` writes a TUM file per robot, the map, the metrics and a figure.
"""

from __future__ import annotations

import heapq
import time
import warnings
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from threadpoolctl import threadpool_limits

from .estimators.base import EstimatorSetup, LandmarkMap
from .estimators.multirobot import Anchor, MultiRobotConfig, MultiRobotEstimator
from .estimators.multirobot_fronts import FrontEnd, FrontEndProcesses, own_frame_setups
from .evaluation.health import check_health
from .evaluation.metrics import ate, landmark_rmse
from .geometry import compose
from .multirobot import MultiRobotDataset
from .stream import UNKNOWN_ID

__all__ = ["RobotTrack", "MultiRobotResult", "MULTIROBOT_KINDS", "load_multirobot", "run_multirobot",
           "evaluate_multirobot", "write_multirobot", "plot_multirobot", "batch_optimum"]

MULTIROBOT_KINDS = {
    "mrclam": "mrclam:DIR — every robot of an MRCLAM dataset folder (mrclam:mrclam/MRCLAM_Dataset1)",
    "msim": "msim:default — the simulated multi-robot world (submap_slam/datasets/multirobot_sim.py)",
}
"""The multi-robot dataset kinds of :func:`load_multirobot` and their usage."""


def load_multirobot(spec: str, seed: int = 0, options: dict[str, Any] | None = None) -> MultiRobotDataset:
    """The multi-robot dataset named by ``spec``: ``mrclam:DIR`` (no ``#N``: all robots;
    ``options`` the fields of :class:`~submap_slam.datasets.mrclam_multi.MRCLAMMultiConfig`) or
    ``msim:default`` (``options`` those of
    :class:`~submap_slam.datasets.multirobot_sim.MultiRobotWorldConfig`, simulated with ``seed``)."""
    from .datasets.mrclam_multi import mrclam_multi_kind
    from .datasets.multirobot_sim import multirobot_sim_kind, simulate_multirobot

    kind, _, arg = spec.partition(":")
    if kind == "mrclam":
        return mrclam_multi_kind(arg, dict(options or {})).load()
    if kind == "msim":
        return simulate_multirobot(multirobot_sim_kind(arg, dict(options or {})), seed)
    raise ValueError(f"multi-robot dataset {spec!r}: use one of: {'; '.join(MULTIROBOT_KINDS.values())}")


@dataclass(frozen=True)
class RobotTrack:
    """One robot's part of a multi-robot result.

    Attributes:
        name: the robot's name.
        times: ``(K + 1,)`` s.
        poses: ``(K + 1, 3)`` in the first robot's frame, or in its own frame if not anchored.
        pose_covs: ``(K + 1, 3, 3)``.
        anchored: whether its frame was found.
        anchor: how and when (``None`` if never).
        frame: ``(3,)`` its start in the world as estimated, and ``frame_cov`` ``(3, 3)`` its
            marginal covariance (NaN if not anchored).
    """

    name: str
    times: np.ndarray
    poses: np.ndarray
    pose_covs: np.ndarray
    anchored: bool
    anchor: Anchor | None
    frame: np.ndarray
    frame_cov: np.ndarray


@dataclass(frozen=True)
class MultiRobotResult:
    """What :func:`run_multirobot` returns.

    Attributes:
        dataset: the dataset's name.
        association: ``"known"`` or the front ends' association mode.
        robots: one :class:`RobotTrack` per robot.
        landmarks: the merged map (first robot's frame).
        landmark_truth_ids: ``(M,)`` majority true id of each map landmark's detections.
        detection_edges: ``(E, 4)`` world ``[x_o, y_o, x_t, y_t]`` of the robot-to-robot factors
            (observer and target positions on their final trajectories).
        total_time: s of the whole run; ``finalize_time`` of the final solve.
        diagnostics: counts of the estimator, and ``health``: the divergence guard's verdict
            (:func:`~submap_slam.evaluation.health.check_health` on the global solve's χ² and
            the merged map), which also warns when it flags the run.
    """

    dataset: str
    association: str
    robots: list[RobotTrack]
    landmarks: LandmarkMap
    landmark_truth_ids: np.ndarray
    detection_edges: np.ndarray
    total_time: float
    finalize_time: float
    diagnostics: dict[str, Any] = field(default_factory=dict)


def run_multirobot(dataset: MultiRobotDataset, config: MultiRobotConfig | dict | None = None,
                   blas_threads: int | None = 1) -> MultiRobotResult:
    """Run :class:`~submap_slam.estimators.multirobot.MultiRobotEstimator` on ``dataset``
    (``blas_threads`` as in :func:`submap_slam.runner.run`: one, the fastest for small filters;
    the same in every worker).

    With ``config.parallel_front_ends`` each robot's front end runs in a process of its own
    (:class:`~submap_slam.estimators.multirobot_fronts.FrontEndProcesses`), the global graph
    and the anchoring in this one; the result is the sequential run's, bit for bit, given the
    same ``blas_threads`` (the number of BLAS threads changes the last bits)."""
    t_start = time.perf_counter()  # the workers' start counts
    config = config if isinstance(config, MultiRobotConfig) else MultiRobotConfig.model_validate(config or {})
    with threadpool_limits(limits=blas_threads, user_api="blas"):
        if not config.parallel_front_ends:
            return _run(dataset, config, None, t_start)
        setups = own_frame_setups([EstimatorSetup.from_dataset(d) for d in dataset.robots])
        streams = [list(d.steps) for d in dataset.robots]
        with FrontEndProcesses(setups, config.front_end, streams, not config.known, blas_threads=blas_threads) as workers:
            return _run(dataset, config, workers.fronts, t_start)


def _run(dataset: MultiRobotDataset, config: MultiRobotConfig, fronts: list[FrontEnd] | None,
         t_start: float) -> MultiRobotResult:
    setups = [EstimatorSetup.from_dataset(d) for d in dataset.robots]
    est = MultiRobotEstimator(setups, dataset.robot_sensor, config, fronts)
    streams = [_events(r, d.steps) for r, d in enumerate(dataset.robots)]
    det = dataset.detections
    next_det = 0
    labels: list[list[np.ndarray]] = [[] for _ in dataset.robots]
    ids: list[list[np.ndarray]] = [[] for _ in dataset.robots]
    starts = [d.start_time for d in dataset.robots]
    for t, r, k in heapq.merge(*streams):
        while next_det < len(det) and det.time[next_det] < t - 1e-6:  # every step up to then is processed
            _detect(est, det, next_det, starts)
            next_det += 1
        step = dataset.robots[r].steps[k]
        labels[r].append(est.process(r, step if est.sees_landmark_ids else step.without_ids()))
        ids[r].append(step.observations.landmark_id)
    for n in range(next_det, len(det)):
        _detect(est, det, n, starts)
    t0 = time.perf_counter()
    est.finalize()
    finalize_time = time.perf_counter() - t0

    tracks = []
    for r, d in enumerate(dataset.robots):
        poses, covs = est.trajectory(r)
        frame, frame_cov = est.frame(r)
        tracks.append(RobotTrack(dataset.robot_names[r], d.times, poses, covs, est.anchored(r),
                                 est.robots[r].anchor, frame, frame_cov))
    landmark_map = est.landmark_map()
    votes: dict[int, Counter] = {}
    for r in range(len(dataset.robots)):
        if not est.anchored(r) or not labels[r]:
            continue
        final = est.final_labels(r, np.concatenate(labels[r]))
        for lb, tid in zip(final.tolist(), np.concatenate(ids[r]).tolist()):
            if lb >= 0:
                votes.setdefault(lb, Counter())[tid] += 1
    truth_ids = np.array([votes[lb].most_common(1)[0][0] if lb in votes else UNKNOWN_ID
                          for lb in landmark_map.labels.tolist()], dtype=np.int64)
    edges = _edge_positions(est, tracks)
    mode = "known" if est.known else est.config.front_end.local.association.mode
    diagnostics = est.diagnostics()
    health = check_health(diagnostics, landmark_map.labels, landmark_map.xy, landmark_map.cov, mode)
    diagnostics["health"] = health.as_dict("multirobot", mode)
    if health.flagged:
        warnings.warn(f"multirobot on {dataset.name}: {diagnostics['health']['message']}", RuntimeWarning, stacklevel=3)
    return MultiRobotResult(dataset.name, mode, tracks, landmark_map, truth_ids, edges,
                            time.perf_counter() - t_start, finalize_time, diagnostics)


def _events(robot: int, steps):
    """``(time, robot, step index)`` of each step, in order."""
    return ((s.time, robot, k) for k, s in enumerate(steps))


def _detect(est: MultiRobotEstimator, det, n: int, starts: list[float]) -> None:
    o, t = int(det.observer[n]), int(det.target[n])
    if det.time[n] <= max(starts[o], starts[t]) + 1e-6:
        return  # a robot that has not started has no pose to attach it to
    est.observe_robots(float(det.time[n]), o, t, np.array([det.range[n], det.bearing[n]]))


def _edge_positions(est: MultiRobotEstimator, tracks: list[RobotTrack]) -> np.ndarray:
    rows = []
    for d in est.detections:
        if d.used and tracks[d.observer].anchored and tracks[d.target].anchored:
            rows.append([*tracks[d.observer].poses[d.pose_index[0], :2], *tracks[d.target].poses[d.pose_index[1], :2]])
    return np.array(rows, dtype=float).reshape(-1, 4)


def evaluate_multirobot(result: MultiRobotResult, dataset: MultiRobotDataset) -> dict[str, Any]:
    """Metrics per robot and merged.

    Per robot: ``ate_world`` (m, RMS position error in the first robot's frame, no alignment:
    the frame found counts), ``ate_aligned`` (m, after aligning that robot's path alone: its
    own shape), ``anchored``, ``anchor_how``, ``anchor_time`` (s after the first robot's
    start), ``frame_error`` (``[dx, dy, dθ]`` of its estimated start against the truth) and
    ``frame_sigma`` (the marginal σ of that start), ``frame_nees`` (χ²₃ of that error).
    Merged: ``ate_world`` over every anchored robot's poses, landmark RMSE (no alignment) and
    the map's size against the true landmarks seen.
    """
    out: dict[str, Any] = {"dataset": result.dataset, "association": result.association, "robots": {}}
    t0 = dataset.robots[0].start_time
    errors = []
    for track, data in zip(result.robots, dataset.robots):
        truth = data.truth.poses
        row: dict[str, Any] = {"anchored": track.anchored, "steps": len(track.poses) - 1,
                               "ate_aligned": ate(track.poses, truth, align=True).rmse}
        if track.anchor is not None:
            row["anchor_how"], row["anchor_time"] = track.anchor.how, float(track.anchor.time - t0)
        if track.anchored:
            e = np.linalg.norm(track.poses[:, :2] - truth[:, :2], axis=1)
            e = e[np.isfinite(e)]
            errors.append(e)
            row["ate_world"] = float(np.sqrt(np.mean(e**2)))
            first = np.flatnonzero(np.isfinite(truth).all(axis=1))[0]
            ferr = track.poses[first] - truth[first]
            ferr[2] = (ferr[2] + np.pi) % (2 * np.pi) - np.pi
            row["frame_error"] = ferr.tolist()
            if np.all(np.isfinite(track.frame_cov)):
                row["frame_sigma"] = np.sqrt(np.diag(track.frame_cov)).tolist()
                row["frame_nees"] = float(ferr @ np.linalg.solve(track.frame_cov + 1e-12 * np.eye(3), ferr))
        out["robots"][track.name] = row
    merged: dict[str, Any] = {"anchored": sum(t.anchored for t in result.robots), "robots": len(result.robots)}
    if errors:
        allerr = np.concatenate(errors)
        merged["ate_world"] = float(np.sqrt(np.mean(allerr**2)))
    truth = dataset.robots[0].truth
    lm = result.landmarks
    keep = result.landmark_truth_ids >= 0
    _, first = np.unique(result.landmark_truth_ids[keep], return_index=True)
    ids, xy = result.landmark_truth_ids[keep][first], lm.xy[keep][first]
    rmse, matched = landmark_rmse(ids, xy, truth.landmark_ids, truth.landmarks)
    merged.update({"landmark_rmse": rmse, "landmarks_matched": matched, "map_size": len(lm),
                   "true_landmarks_seen": len(np.unique(result.landmark_truth_ids[keep]))})
    out["merged"] = merged
    out["detection_factors"] = int(result.diagnostics.get("detection_factors", 0))
    out["time"] = result.total_time
    return out


def write_multirobot(result: MultiRobotResult, dataset: MultiRobotDataset, out_dir: str | Path,
                     plot: bool = True) -> dict[str, Any]:
    """Write ``<robot>.tum`` per robot, ``landmarks.csv``, ``metrics.json`` and (``plot``)
    ``multirobot.png`` into ``out_dir`` (created); returns the metrics."""
    from .reporting.io import write_json, write_landmarks_csv, write_tum

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    for track in result.robots:
        write_tum(out / f"{track.name}.tum", track.times, track.poses)
    write_landmarks_csv(out / "landmarks.csv", result.landmarks, result.landmark_truth_ids)
    metrics = evaluate_multirobot(result, dataset)
    write_json(out / "metrics.json", {**metrics, "diagnostics": result.diagnostics})
    if plot:
        plot_multirobot(result, dataset, out / "multirobot.png")
    return metrics


def plot_multirobot(result: MultiRobotResult, dataset: MultiRobotDataset, path: str | Path) -> None:
    """Every anchored path, the true paths (thin), the merged map, the true landmarks and the
    robot-to-robot factors (grey segments), in the first robot's frame."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 7))
    colours = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    for n, (track, data) in enumerate(zip(result.robots, dataset.robots)):
        c = colours[n % len(colours)]
        ax.plot(*data.truth.poses[:, :2].T, color=c, lw=0.5, alpha=0.4)
        if track.anchored:
            how = f"{track.anchor.how} at {track.anchor.time - dataset.robots[0].start_time:.0f} s" if track.anchor else ""
            ax.plot(*track.poses[:, :2].T, color=c, lw=1.2, label=f"{track.name} ({how})")
        else:
            ax.plot([], [], color=c, label=f"{track.name} (not anchored)")
    for x0, y0, x1, y1 in result.detection_edges:
        ax.plot([x0, x1], [y0, y1], color="0.5", lw=0.4, alpha=0.5)
    truth = dataset.robots[0].truth
    ax.scatter(*truth.landmarks.T, marker="+", color="k", s=40, label="true landmarks")
    ax.scatter(*result.landmarks.xy.T, marker="o", facecolors="none", edgecolors="C3", s=30, label="merged map")
    ax.set_aspect("equal")
    ax.set_title(f"{result.dataset}: {len(result.robots)} robots, {result.association} ids, "
                 f"{len(result.detection_edges)} robot-robot factors")
    ax.legend(fontsize=7, loc="best")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def batch_optimum(dataset: MultiRobotDataset, result: MultiRobotResult) -> tuple[list[np.ndarray | None], dict]:
    """The batch maximum-likelihood solution over every anchored robot's data with landmark ids
    and robot-to-robot detections (:func:`~submap_slam.fusion.multirobot.batch_multirobot`),
    started from ``result``'s trajectories. Returns per robot its ``(K + 1, 3)`` poses (``None``
    for a robot ``result`` did not anchor: no start for it) and the solver's statistics."""
    from .fusion.multirobot import batch_multirobot

    used = [r for r, t in enumerate(result.robots) if t.anchored]
    motions, detections = [], []
    for r in used:
        data = dataset.robots[r]
        deltas, covs, index, zs, ids = [], [], [], [], []
        for k, step in enumerate(data.steps):
            u = np.asarray(step.control, float)
            Q = step.control_cov if step.control_cov is not None else data.motion.noise_cov(u, step.dt)
            delta, cov = data.motion.relative_motion(u, step.dt, np.asarray(Q, float))
            deltas.append(delta)
            covs.append(cov)
            obs = step.observations
            ok = (obs.landmark_id >= 0) & np.isfinite(obs.range) & np.isfinite(obs.bearing) & (obs.range > 0)
            if np.any(ok):
                index.append(np.full(int(ok.sum()), k + 1))
                zs.append(obs.z[ok])
                ids.append(obs.landmark_id[ok])
        cat = (lambda a, shape: np.concatenate(a) if a else np.zeros(shape))
        motions.append((np.array(deltas).reshape(-1, 3), np.array(covs).reshape(-1, 3, 3)))
        detections.append((cat(index, 0).astype(np.int64), cat(zs, (0, 2)), cat(ids, 0).astype(np.int64)))
    slot = {r: n for n, r in enumerate(used)}
    det = dataset.detections
    pairs = []
    for n in range(len(det)):
        o, t = int(det.observer[n]), int(det.target[n])
        if o in slot and t in slot:
            k_o = int(np.searchsorted(dataset.robots[o].times, det.time[n] + 1e-6) - 1)
            k_t = int(np.searchsorted(dataset.robots[t].times, det.time[n] + 1e-6) - 1)
            if k_o > 0 and k_t > 0:
                pairs.append((slot[o], k_o, slot[t], k_t, det.z[n]))
    first = dataset.robots[0]
    poses, _, stats = batch_multirobot(first.initial_pose, first.initial_cov, [result.robots[r].poses for r in used],
                                       motions, detections, first.sensor, pairs, dataset.robot_sensor.R)
    out: list[np.ndarray | None] = [None] * len(result.robots)
    for r, p in zip(used, poses):
        out[r] = p
    return out, stats
