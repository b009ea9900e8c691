#!/usr/bin/env python
"""The project's ``isam2`` against iSAM2 driven by hand in plain GTSAM, on the Victoria Park iSAM file.

The hand-driven run is what a GTSAM user would write (:func:`hand_driven`): the file read by the
project's loader (``isam:victoria_park/victoriaPark.txt``, Cartesian detections) and nothing else
of the project; a tight prior on pose 0, one ``BetweenFactorPose2`` per step with the file's
covariance, one ``BearingRangeFactor2D`` per detection with the Cartesian noise propagated to
first order (σ_bearing = σ/r, σ_range = σ for the file's isotropic σ), GTSAM's default
``ISAM2Params``, one ``ISAM2.update`` per step, each new pose predicted from iSAM2's estimate of
the previous one, each new landmark from its first sighting; ``calculateEstimate`` at the end,
no marginals. A second hand-driven run is the same with the file's exact Cartesian error, one
``gtsam_unstable.DeltaFactor`` per detection (shipped in the ``gtsam`` wheel). The project's run is ``runner.run("isam2", dataset)`` with its defaults
(covariances included). Both are measured against ``batch`` (the exact Cartesian factors,
started from an iSAM2 pass): the largest and the RMS pose-position distance and the largest
landmark distance. One run each, in one process, one after the other: the ratio of the two
times is the figure (the machine is shared; absolute times are noisy).

Run from the repository root::

    python benchmarks/isam2_reference.py            # the whole file, a few minutes
    python benchmarks/isam2_reference.py --quick    # its first 800 steps, seconds

Outputs (``--out``, default ``benchmarks/results``): ``isam2_reference.md``, ``isam2_reference.json``,
``isam2_reference.png`` (the per-step times of both runs).
"""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

from submap_slam.bench import (benchmark_parser, cpus_line, default_text, first_steps, load_text, machine_info,
                               versions_text, write_json)

SPEC = "isam:victoria_park/victoriaPark.txt"
QUICK_STEPS = 800
BATCH_CONFIG = {"initialisation": "isam2", "covariances": False}


def hand_driven(dataset, factor: str = "bearing_range") -> dict[str, Any]:
    """iSAM2 as a GTSAM user drives it (see the module docstring), with ``BearingRangeFactor2D``
    (``factor="bearing_range"``) or ``DeltaFactor`` (``"delta"``): poses ``(K + 1, 3)``, landmark
    id → ``(2,)``, the per-step wall times (s) and the total."""
    import gtsam
    import gtsam_unstable

    sigma_x, sigma_y = dataset.sensor.sigma_x, dataset.sensor.sigma_y
    if sigma_x != sigma_y:
        raise ValueError(f"the hand-driven reference assumes an isotropic sensor, got σ {sigma_x}, {sigma_y}")
    X = lambda k: gtsam.symbol("x", k)  # noqa: E731
    L = lambda j: gtsam.symbol("l", j)  # noqa: E731
    point_noise = gtsam.noiseModel.Isotropic.Sigma(2, sigma_x)
    t_start = time.perf_counter()
    isam = gtsam.ISAM2(gtsam.ISAM2Params())
    graph, values = gtsam.NonlinearFactorGraph(), gtsam.Values()
    pose = gtsam.Pose2(*dataset.initial_pose)
    graph.add(gtsam.PriorFactorPose2(X(0), pose, gtsam.noiseModel.Isotropic.Sigma(3, 1e-6)))
    values.insert(X(0), pose)
    isam.update(graph, values)
    seen: set[int] = set()
    step_times = []
    for k, step in enumerate(dataset.steps):
        t0 = time.perf_counter()
        graph, values = gtsam.NonlinearFactorGraph(), gtsam.Values()
        delta = gtsam.Pose2(*step.control)
        graph.add(gtsam.BetweenFactorPose2(X(k), X(k + 1), delta, gtsam.noiseModel.Gaussian.Covariance(step.control_cov)))
        pose = pose.compose(delta)
        values.insert(X(k + 1), pose)
        obs = step.observations
        for x, y, j in zip(obs.range.tolist(), obs.bearing.tolist(), obs.landmark_id.tolist()):
            if factor == "delta":
                graph.add(gtsam_unstable.DeltaFactor(X(k + 1), L(j), np.array([x, y]), point_noise))
            else:
                r = float(np.hypot(x, y))
                noise = gtsam.noiseModel.Diagonal.Sigmas(np.array([sigma_x / r, sigma_x]))
                graph.add(gtsam.BearingRangeFactor2D(X(k + 1), L(j), gtsam.Rot2(np.arctan2(y, x)), r, noise))
            if j not in seen:
                seen.add(j)
                values.insert(L(j), pose.transformFrom(gtsam.Point2(x, y)))
        isam.update(graph, values)
        pose = isam.calculateEstimatePose2(X(k + 1))
        step_times.append(time.perf_counter() - t0)
    estimate = isam.calculateEstimate()
    total = time.perf_counter() - t_start
    poses = gtsam.utilities.extractPose2(estimate).reshape(-1, 3)
    landmarks = {j: np.asarray(estimate.atPoint2(L(j))) for j in sorted(seen)}
    return {"poses": poses, "landmarks": landmarks, "step_times": np.array(step_times), "total_s": total}


def distances(poses: np.ndarray, landmarks: dict[int, np.ndarray], ref) -> dict[str, float]:
    """Largest and RMS pose-position distance (m) and largest landmark distance (m) to ``ref``
    (a ``runner.Result``)."""
    d = np.linalg.norm(poses[:, :2] - ref.poses[:, :2], axis=1)
    ref_xy = dict(zip(ref.landmarks.labels.tolist(), ref.landmarks.xy))
    dl = [float(np.linalg.norm(xy - ref_xy[j])) for j, xy in landmarks.items()]
    return {"pose_max_m": float(d.max()), "pose_rms_m": float(np.sqrt(np.mean(d**2))), "landmark_max_m": max(dl, default=0.0)}


def measure(steps: int | None, config: dict[str, Any]) -> dict[str, Any]:
    """Load the file (its first ``steps`` steps), run batch, the hand-driven iSAM2 runs and the
    project's (``config``: its configuration)."""
    from submap_slam.datasets import load_dataset
    from submap_slam.runner import run

    dataset = first_steps(load_dataset(SPEC), steps)
    batch = run("batch", dataset, BATCH_CONFIG)
    hand = hand_driven(dataset)
    hand_delta = hand_driven(dataset, "delta")
    ours = run("isam2", dataset, config)
    ours_landmarks = dict(zip(ours.landmarks.labels.tolist(), ours.landmarks.xy))
    d = ours.diagnostics
    rows = [
        {"run": "hand-driven GTSAM iSAM2", "total_s": hand["total_s"], "median_step_ms": 1e3 * np.median(hand["step_times"]),
         "worst_step_s": float(hand["step_times"].max()), "finalize_s": None,
         **distances(hand["poses"], hand["landmarks"], batch)},
        {"run": "hand-driven GTSAM iSAM2, DeltaFactor", "total_s": hand_delta["total_s"],
         "median_step_ms": 1e3 * np.median(hand_delta["step_times"]), "worst_step_s": float(hand_delta["step_times"].max()),
         "finalize_s": None, **distances(hand_delta["poses"], hand_delta["landmarks"], batch)},
        {"run": "submap_slam isam2" + (f" {config}" if config else ""), "total_s": ours.total_time, "median_step_ms": 1e3 * np.median(ours.step_times),
         "worst_step_s": float(ours.step_times.max()), "finalize_s": ours.finalize_time,
         **distances(ours.poses, ours_landmarks, batch)},
    ]
    return {
        "dataset": dataset.name, "steps": len(dataset.steps), "isam2_config": config, "rows": rows,
        "ratio": ours.total_time / hand["total_s"],
        "batch": {"total_s": batch.total_time, "final_error": batch.diagnostics.get("final_error")},
        "isam2_diagnostics": {k: d.get(k) for k in ("final_iterations", "final_error", "error_after_last_step",
                                                     "covariance_method", "warnings")},
        "step_times": {"hand": hand["step_times"].tolist(), "ours": ours.step_times.tolist()},
    }


COLUMNS = [("run", "run", ""), ("total_s", "total [s]", ".1f"), ("median_step_ms", "median step [ms]", ".2f"),
           ("worst_step_s", "worst step [s]", ".3f"), ("finalize_s", "finalize [s]", ".2f"),
           ("pose_max_m", "pose to batch, max [m]", ".4f"), ("pose_rms_m", "pose to batch, RMS [m]", ".4f"),
           ("landmark_max_m", "landmark to batch, max [m]", ".4f")]


def _cell(value, fmt: str) -> str:
    return "–" if value is None else format(value, fmt)


def write_outputs(out: Path, result: dict[str, Any], info: dict[str, Any], quick: bool) -> None:
    """The markdown table, the JSON record and the per-step figure."""
    out.mkdir(parents=True, exist_ok=True)
    lines = [f"# isam2 against hand-driven GTSAM iSAM2: {result['dataset']} ({result['steps']} steps"
             + (", --quick" if quick else "") + ")", "",
             "| " + " | ".join(h for _, h, _ in COLUMNS) + " |", "|" + "---|" * len(COLUMNS)]
    lines += ["| " + " | ".join(_cell(row.get(k), f) for k, _, f in COLUMNS) + " |" for row in result["rows"]]
    lines += ["", f"Ratio of total times (submap_slam / hand-driven): **{result['ratio']:.2f}**. "
              f"Reference: `batch` {BATCH_CONFIG} ({result['batch']['total_s']:.1f} s, ½χ² {result['batch']['final_error']:.6g}).",
              "", f"isam2 diagnostics: {result['isam2_diagnostics']}", "",
              "## Machine", "", cpus_line(info), versions_text(info), load_text(info), ""]
    (out / "isam2_reference.md").write_text("\n".join(lines))
    write_json(out / "isam2_reference.json", {"machine": info, "quick": quick, **result}, indent=1)
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(8, 4))
    for key, label in (("hand", "hand-driven GTSAM iSAM2"), ("ours", "submap_slam isam2")):
        ax.plot(1e3 * np.array(result["step_times"][key]), lw=0.5, label=label)
    ax.set(xlabel="step", ylabel="wall time [ms]", yscale="log", title=result["dataset"])
    ax.legend()
    fig.tight_layout()
    fig.savefig(out / "isam2_reference.png", dpi=120)
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    parser = benchmark_parser(__doc__, __file__, f"the first {QUICK_STEPS} steps")
    parser.add_argument("--config", type=json.loads, default={}, metavar="JSON",
                        help="configuration of the project's isam2 (default {})")
    parser.add_argument("--steps", type=int, default=None,
                        help=f"use only the first STEPS steps of the file {default_text('all', QUICK_STEPS)}")
    args = parser.parse_args(argv)
    steps = args.steps if args.steps is not None else (QUICK_STEPS if args.quick else None)
    result = measure(steps, args.config)
    write_outputs(args.out, result, machine_info(gtsam=True), args.quick)
    for row in result["rows"]:
        print(", ".join(f"{h} {_cell(row.get(k), f)}" for k, h, f in COLUMNS))
    print(f"ratio {result['ratio']:.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
