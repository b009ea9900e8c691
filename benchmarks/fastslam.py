#!/usr/bin/env python
"""FastSLAM 1.0 and 2.0 (``fastslam1``, ``fastslam2``): accuracy on the simulated and real datasets beside the EKF, time per step against the particles and the landmarks, and consistency over Monte Carlo runs.

Four parts, each ``runner.run(method, dataset, config)`` and ``evaluation.evaluate``:

1. **Accuracy**: the toolbox world (``sim:toolbox``, seed 1: one loop, 3962 steps), raw Victoria
   Park (``vp``, ``nn``: ATE against the GPS), the I-SLSJF worlds (535 and 8240 steps) and MRCLAM
   dataset 1 robot 1, with 100 particles (the toolbox's FastSLAM), ``known`` and ``nn``
   association, beside ``ekf`` in the same mode. Each run in a fresh subprocess, killed after
   ``--timeout`` s (then a row with its status); with ``--quick`` three truncated runs in this process.
2. **Time per step against the particles**: the toolbox world (0.1 s steps, a scan every second
   step), known association, its first ``--steps`` steps, M = 10 … 1000: the median time of the
   steps with a scan and of those without, and the exponent of a log-log fit over M ≥ 100.
3. **Time per step against the landmarks**: the procedural world of the scaling benchmarks
   (``bench.FAST_WORLD``) with more and more landmarks, 100 particles, known association: the
   median step time over the last 20 % of the steps (the map at its fullest), the map's size,
   the storage blocks in use against ``M · n / B`` (what copying every map would hold), and the
   exponent of a log-log fit (0 would be O(M log n) at these sizes; 1 an O(M n) step).
4. **Consistency**: the toolbox world driven twice round, ``--seeds`` Monte Carlo runs (noise
   seeds), known association, 100 particles, ``estimate="mean"`` (the weighted particle mean and
   spread, the filter's marginal): the robot's ANEES per step (χ²₃: 3 when consistent), its mean
   over each quarter of the run, against the EKF's and the 95 % bounds of ``--seeds`` runs.

Run from the repository root::

    python benchmarks/fastslam.py            # full run, ~20-25 min on a loaded 2-core machine
    python benchmarks/fastslam.py --quick    # smoke run, truncated worlds, < 1 min

Outputs (``--out``, default ``benchmarks/results``): ``fastslam.md`` (the four tables),
``fastslam.json`` (every number, the settings, the machine) and ``fastslam.png`` (step time
against M and n, ANEES along the run).
"""

from __future__ import annotations

import sys
import time
from pathlib import Path
from typing import Any

from submap_slam.bench import (
    FAST_WORLD,
    add_child_options,
    benchmark_parser,
    cpus_line,
    default_text,
    first_steps,
    load_average,
    load_text,
    machine_info,
    peak_rss_mb,
    run_child,
    serve_child,
    versions_text,
    write_json,
)
from submap_slam.reporting.tables import format_cell, markdown_table

PARTICLES = 100
KNOWN = {"association": {"mode": "known"}}
NN = {"association": {"mode": "nn"}}


def _fs(mode: dict, **extra) -> dict:
    return {**mode, "particles": PARTICLES, **extra}


# (dataset key, dataset label, spec, [(method, association label, config)])
DATASETS: list[tuple[str, str, str, list[tuple[str, str, dict]]]] = [
    ("toolbox", "toolbox world, one loop (seed 1)", "sim:toolbox",
     [(m, a, cfg) for a, mode in (("known", KNOWN), ("nn", NN))
      for m, cfg in (("ekf", mode), ("fastslam1", _fs(mode)), ("fastslam2", _fs(mode)))]),
    ("vp", "Victoria Park, raw logs (no ids), against the GPS", "vp",
     [("ekf", "nn", NN), ("fastslam1", "nn", _fs(NN)), ("fastslam2", "nn", _fs(NN))]),
    ("islsjf535", "I-SLSJF world, 535 steps", "islsjf:islsjf/535_data_5_local_maps",
     [("ekf", "known", KNOWN), ("fastslam1", "known", _fs(KNOWN)), ("fastslam2", "known", _fs(KNOWN)),
      ("ekf", "nn", NN), ("fastslam1", "nn", _fs(NN)), ("fastslam2", "nn", _fs(NN))]),
    ("mrclam1", "MRCLAM dataset 1, robot 1", "mrclam:mrclam/MRCLAM_Dataset1#1",
     [("ekf", "known", KNOWN), ("fastslam1", "known", _fs(KNOWN)), ("fastslam2", "known", _fs(KNOWN))]),
    ("islsjf8240", "I-SLSJF world, 8240 steps", "islsjf:islsjf/8240_data_50_local_maps",
     [("ekf", "known", KNOWN), ("fastslam1", "known", _fs(KNOWN)), ("fastslam2", "known", _fs(KNOWN))]),
]
QUICK_RUNS = {("toolbox", "fastslam1", "nn"): 300, ("toolbox", "fastslam2", "nn"): 300,
              ("islsjf535", "fastslam2", "known"): 150}  # (dataset, method, association) -> steps kept in --quick
QUICK_PARTICLES = 20

PARTICLE_COUNTS, QUICK_PARTICLE_COUNTS = (10, 30, 100, 300, 1000), (10, 100)
TIMING_STEPS, QUICK_TIMING_STEPS = 300, 60
LANDMARK_COUNTS, QUICK_LANDMARK_COUNTS = (100, 300, 1000, 2000), (100, 300)
LANDMARK_STEPS, QUICK_LANDMARK_STEPS = 1500, 80
SEEDS, QUICK_SEEDS = 5, 2
CONSISTENCY_STEPS_QUICK = 200
TIMEOUT = 600.0

ACCURACY_COLUMNS = [
    ("dataset", "dataset", ""), ("method", "method", ""), ("association", "association", ""),
    ("ate", "ATE [m]", ".3f"), ("ate_reference", "ATE vs GPS [m]", ".2f"), ("landmarks", "landmarks", "d"),
    ("true_landmarks", "true landmarks", "d"), ("landmark_rmse", "landmark RMSE [m]", ".3f"),
    ("pose_nees", "robot NEES", ".1f"), ("resamples", "resamplings", "d"), ("total_time", "time [s]", ".1f"),
    ("step_median_ms", "median step [ms]", ".2f"), ("peak_rss_mb", "peak RSS [MB]", ".0f"), ("status", "status", ""),
]
PARTICLE_COLUMNS = [
    ("particles", "M", "d"), ("scan_median_ms", "scan step [ms]", ".2f"), ("motion_median_ms", "motion-only step [ms]", ".3f"),
    ("scan_us_per_particle", "scan step per particle [µs]", ".1f"), ("ate", "ATE [m]", ".3f"),
]
LANDMARK_COLUMNS = [
    ("n_target", "world target", "d"), ("landmarks", "landmarks in map", "d"), ("steps", "steps", "d"),
    ("late_median_ms", "late median step [ms]", ".2f"), ("blocks_in_use", "blocks in use", "d"),
    ("block_share", "blocks·B / (M·n)", ".3f"), ("block_copies_per_step", "block copies / step", ".1f"),
]
CONSISTENCY_COLUMNS = [
    ("method", "method", ""), ("q1", "ANEES 1st quarter", ".1f"), ("q2", "2nd", ".1f"), ("q3", "3rd", ".1f"),
    ("q4", "4th", ".1f"), ("ate_mean", "mean ATE [m]", ".3f"), ("sigma_mean", "mean σ_xy [m]", ".3f"),
]


# --------------------------------------------------------------------------- one accuracy run (child)


def measure(spec: dict[str, Any]) -> dict[str, Any]:
    """Load ``spec["dataset"]`` (its first ``spec["steps"]`` steps if given), run the method, score it."""
    import warnings

    import numpy as np

    from submap_slam import evaluation, runner
    from submap_slam.datasets import load_dataset

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the loaders' notes on dropped detections; the runner's health warning
        dataset = first_steps(load_dataset(spec["dataset"], seed=1), spec.get("steps"))
        result = runner.run(spec["method"], dataset, spec["config"])
    scores = evaluation.evaluate(result, dataset)
    d = result.diagnostics
    truth = dataset.truth
    seen = np.unique(np.concatenate([s.observations.landmark_id for s in dataset.steps] or [np.zeros(0, int)]))
    return {
        "ate": scores["ate"], "ate_reference": scores["ate_reference"], "landmarks": scores["landmarks"],
        "true_landmarks": int(np.count_nonzero(seen >= 0)) if truth is not None else None,
        "landmark_rmse": scores["landmark_rmse"], "pose_nees": scores["pose_nees"],
        "resamples": d.get("resamples"), "total_time": scores["total_time"],
        "step_median_ms": 1e3 * scores["step_median"], "peak_rss_mb": peak_rss_mb(), "steps": len(dataset.steps),
        "status": "ok",
    }


def accuracy(quick: bool, timeout: float, progress: bool) -> list[dict[str, Any]]:
    rows = []
    for key, label, spec, runs in DATASETS:
        for method, assoc, config in runs:
            if quick and (key, method, assoc) not in QUICK_RUNS:
                continue
            if quick:
                config = {**config, "particles": QUICK_PARTICLES} if method.startswith("fastslam") else config
            child = {"dataset": spec, "method": method, "config": config,
                     "steps": QUICK_RUNS[key, method, assoc] if quick else None}
            t0 = time.perf_counter()
            if quick:  # in this process: a fresh interpreter's imports would take most of the minute
                row = measure(child)
            else:
                row = run_child(__file__, child, timeout, label=f"{method} {assoc} on {key}").outcome_row(timeout)
            rows.append({"dataset": key, "dataset_label": label, "method": method, "association": assoc,
                         "config": config, **row})
            if progress:
                print(f"  {key:10s} {method:9s} {assoc:5s} {row.get('ate', float('nan'))!s:>8.8} m  "
                      f"{time.perf_counter() - t0:6.1f} s  {row['status']}", flush=True)
    return rows


# --------------------------------------------------------------------------- timing and consistency (this process)


def _fit_exponent(x: list[float], y: list[float]) -> float | None:
    import numpy as np

    if len(x) < 2:
        return None
    return float(np.polyfit(np.log(x), np.log(y), 1)[0])


def timing_particles(quick: bool) -> tuple[list[dict[str, Any]], float | None]:
    import numpy as np

    from submap_slam import evaluation, runner
    from submap_slam.datasets import ToolboxWorldConfig, simulate

    steps = QUICK_TIMING_STEPS if quick else TIMING_STEPS
    world = first_steps(simulate(ToolboxWorldConfig(dt=0.1, observe_every=2), seed=1), steps)
    scan = np.array([len(s.observations) > 0 for s in world.steps])
    rows = []
    for M in QUICK_PARTICLE_COUNTS if quick else PARTICLE_COUNTS:
        r = runner.run("fastslam2", world, {**KNOWN, "particles": M})
        scan_ms = 1e3 * float(np.median(r.step_times[scan]))
        rows.append({"particles": M, "scan_median_ms": scan_ms,
                     "motion_median_ms": 1e3 * float(np.median(r.step_times[~scan])),
                     "scan_us_per_particle": 1e3 * scan_ms / M, "ate": evaluation.evaluate(r, world)["ate"]})
    big = [row for row in rows if row["particles"] >= 100]
    return rows, _fit_exponent([r["particles"] for r in big], [r["scan_median_ms"] for r in big])


def timing_landmarks(quick: bool) -> tuple[list[dict[str, Any]], float | None]:
    import numpy as np

    from submap_slam import runner
    from submap_slam.datasets import ProceduralWorldConfig, simulate
    from submap_slam.estimators import EstimatorSetup, make_estimator

    steps = QUICK_LANDMARK_STEPS if quick else LANDMARK_STEPS
    rows = []
    for n in QUICK_LANDMARK_COUNTS if quick else LANDMARK_COUNTS:
        world = simulate(ProceduralWorldConfig(n_landmarks=n, n_steps=steps, **FAST_WORLD), 1)
        est = make_estimator("fastslam2", EstimatorSetup.from_dataset(world), {**KNOWN, "particles": PARTICLES})
        r = runner.run(est, world)
        late = r.step_times[-max(1, len(r.step_times) // 5):]
        d = r.diagnostics
        mapped = len(r.landmarks)
        rows.append({"n_target": n, "landmarks": mapped, "steps": len(world.steps),
                     "late_median_ms": 1e3 * float(np.median(late)), "blocks_in_use": d["blocks_in_use"],
                     "block_share": d["blocks_in_use"] * est.config.block_size / max(1, PARTICLES * mapped),
                     "block_copies_per_step": d["block_copies"] / len(world.steps)})
    return rows, _fit_exponent([r["landmarks"] for r in rows], [r["late_median_ms"] for r in rows])


def consistency(quick: bool, seeds: int) -> tuple[list[dict[str, Any]], dict[str, list[float]], tuple[float, float]]:
    import numpy as np

    from submap_slam import runner
    from submap_slam.datasets import ToolboxWorldConfig, simulate
    from submap_slam.evaluation import metrics

    configs = {"ekf": KNOWN, "fastslam1": _fs(KNOWN, estimate="mean"), "fastslam2": _fs(KNOWN, estimate="mean")}
    nees = {m: [] for m in configs}
    err = {m: [] for m in configs}
    sig = {m: [] for m in configs}
    for seed in range(1, seeds + 1):
        world = simulate(ToolboxWorldConfig(dt=0.1, observe_every=2, loops=2), seed=seed)
        if quick:
            world = first_steps(world, CONSISTENCY_STEPS_QUICK)
        for m, cfg in configs.items():
            r = runner.run(m, world, {**cfg, "seed": seed} if m != "ekf" else cfg)
            nees[m].append(metrics.pose_nees(r.poses[1:], r.pose_covs[1:], world.truth.poses[1:]))
            err[m].append(np.hypot(*(r.poses[1:, :2] - world.truth.poses[1:, :2]).T))
            sig[m].append(np.sqrt(r.pose_covs[1:, 0, 0] + r.pose_covs[1:, 1, 1]))
    rows, curves = [], {}
    for m in configs:
        curve = metrics.anees(np.array(nees[m]))
        curves[m] = curve.tolist()
        quarters = np.array_split(curve, 4)
        rows.append({"method": m, **{f"q{i + 1}": float(np.nanmean(q)) for i, q in enumerate(quarters)},
                     "ate_mean": float(np.mean(err[m])), "sigma_mean": float(np.mean(sig[m]))})
    return rows, curves, metrics.anees_bounds(seeds, 3)


# --------------------------------------------------------------------------- report


def figure(path: Path, particles, landmarks, curves, bounds) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(1, 3, figsize=(15, 4.2))
    ax[0].loglog([r["particles"] for r in particles], [r["scan_median_ms"] for r in particles], "o-", label="scan step")
    ax[0].loglog([r["particles"] for r in particles], [r["motion_median_ms"] for r in particles], "s--",
                 label="motion-only step")
    ax[0].set(xlabel="particles M", ylabel="median step [ms]", title="fastslam2, toolbox world, known ids")
    ax[0].legend()
    ax[1].loglog([r["landmarks"] for r in landmarks], [r["late_median_ms"] for r in landmarks], "o-")
    ax[1].set(xlabel="landmarks in map n", ylabel="late median step [ms]", title=f"fastslam2, M = {PARTICLES}")
    for m, curve in curves.items():
        ax[2].semilogy(curve, label=m, lw=1)
    for b in bounds:
        ax[2].axhline(b, color="k", ls=":", lw=0.8)
    ax[2].set(xlabel="step", ylabel="robot ANEES (χ²₃: 3)", title="consistency, toolbox world twice round")
    ax[2].legend()
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    parser = benchmark_parser(__doc__, __file__, "three runs on the toolbox world and I-SLSJF 535 truncated, 20 particles; "
                              "M = 10, 100; two small maps; 2 seeds of 200 steps")
    parser.add_argument("--timeout", type=float, default=TIMEOUT,
                        help=f"s, wall-time limit of one accuracy run {default_text(TIMEOUT)}")
    parser.add_argument("--seeds", type=int, default=None,
                        help=f"Monte Carlo runs of the consistency part {default_text(SEEDS, QUICK_SEEDS)}")
    parser.add_argument("--skip-accuracy", action="store_true", help="only the timing and consistency parts (default: all)")
    add_child_options(parser)
    args = parser.parse_args(argv)
    if serve_child(args, measure):
        return 0
    seeds = args.seeds or (QUICK_SEEDS if args.quick else SEEDS)
    args.out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    info = machine_info()
    print("accuracy ...", flush=True)
    acc = [] if args.skip_accuracy else accuracy(args.quick, args.timeout, progress=True)
    print("time against particles ...", flush=True)
    particles, m_exp = timing_particles(args.quick)
    print("time against landmarks ...", flush=True)
    landmarks, n_exp = timing_landmarks(args.quick)
    print("consistency ...", flush=True)
    cons, curves, bounds = consistency(args.quick, seeds)
    wall = time.perf_counter() - t0
    info["load_average_end"] = load_average()

    md = [f"# FastSLAM benchmark{' (--quick)' if args.quick else ''}", "",
          f"`python benchmarks/fastslam.py{' --quick' if args.quick else ''}`: {wall / 60:.1f} min wall.", "",
          cpus_line(info), f"- load average {load_text(info)}", f"- {versions_text(info)}", "",
          f"## Accuracy ({QUICK_PARTICLES if args.quick else PARTICLES} particles; ekf alongside in the same mode)", "",
          markdown_table(acc, ACCURACY_COLUMNS), "",
          ("ATE: SE(2)-aligned RMSE against the truth; raw Victoria Park against the GPS. FastSLAM's trajectory is "
           "the final best particle's path, its covariance the particle spread (robot NEES from it)."), "",
          "## Time per step against the particles (fastslam2, known ids, toolbox world)", "",
          markdown_table(particles, PARTICLE_COLUMNS), "",
          f"Log-log exponent of the scan step over M ≥ 100: {format_cell(m_exp, '.2f')} (1: linear in M).", "",
          f"## Time per step against the landmarks (fastslam2, M = {PARTICLES}, known ids, procedural world)", "",
          markdown_table(landmarks, LANDMARK_COLUMNS), "",
          (f"Log-log exponent of the late step time against the map size: {format_cell(n_exp, '.2f')} "
           "(an O(M·n) step would give 1). `blocks·B / (M·n)`: the storage held against copying every map."), "",
          f"## Consistency ({seeds} Monte Carlo runs, toolbox world twice round, known ids, estimate=mean)", "",
          markdown_table(cons, CONSISTENCY_COLUMNS), "",
          (f"95 % bounds of the ANEES of {seeds} runs: {bounds[0]:.2f} – {bounds[1]:.2f}. "
           "σ_xy: the reported position standard deviation (for FastSLAM the particle spread)."), ""]
    (args.out / "fastslam.md").write_text("\n".join(md))
    write_json(args.out / "fastslam.json", {
        "quick": args.quick, "wall_s": wall, "machine": info, "particles": PARTICLES,
        "accuracy": acc, "time_vs_particles": particles, "particle_exponent": m_exp,
        "time_vs_landmarks": landmarks, "landmark_exponent": n_exp,
        "consistency": cons, "anees_curves": curves, "anees_bounds": list(bounds), "seeds": seeds}, indent=1)
    figure(args.out / "fastslam.png", particles, landmarks, curves, bounds)
    print(f"wrote {args.out / 'fastslam.md'} ({wall:.0f} s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
