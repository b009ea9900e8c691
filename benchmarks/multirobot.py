#!/usr/bin/env python
"""Multi-robot submap SLAM: every robot in the first robot's frame, on MRCLAM dataset 1 (all five robots) and on the simulated multi-robot world.

For each dataset the script runs ``multirobot_runner.run_multirobot`` in four settings —
landmark ids given with robot-to-robot detections and map matching, ids given with detections
only, ids withheld (CCDA without a prior, nearest-neighbour front ends) with detections and
maps, ids withheld with maps only — and reports per robot when and how it got anchored, its
ATE in the first robot's frame (no alignment: the frame found counts) and aligned alone (its
shape), and the error of its recovered start against the marginal σ (χ²₃). Against them: each
robot's single-robot submap run with ids (``runner.run("submap")``, started at its true start,
which the multi-robot run does not know for robots 2…) and the batch optimum over all robots'
data with ids and the robot detections (``multirobot_runner.batch_optimum``, started from the
ids-given multi-robot solution). These runs keep the front ends in the main process; with
``--parallel-check`` the script instead runs each setting twice, front ends in the main
process and one process per robot (``parallel_front_ends``), and reports the difference of the
results and both wall times. Times are wall times on a shared machine.

Run from the repository root::

    python benchmarks/multirobot.py            # MRCLAM 1 first 300 s and the simulated world
    python benchmarks/multirobot.py --quick    # first 30 s, 150 simulated steps
    python benchmarks/multirobot.py --duration 1500 --datasets mrclam --settings known nn --name multirobot_full
    python benchmarks/multirobot.py --parallel-check --duration 200 --settings known nn --name multirobot_parallel

Outputs (``--out``, default ``benchmarks/results``; ``--name`` replaces ``multirobot``):
``multirobot.md``, ``multirobot.json``, ``multirobot_mrclam.png``, ``multirobot_sim.png``.
"""

from __future__ import annotations

import math
import sys
import time
import warnings
from pathlib import Path
from typing import Any

import numpy as np

from submap_slam.bench import benchmark_parser, default_text, machine_info, versions_text, write_json

DURATION, QUICK_DURATION = 300.0, 30.0
SIM_STEPS, QUICK_SIM_STEPS = 500, 150
FRONT = {"covariances": False, "smooth_paths": False, "final_batch": False, "relocalisation": {"enabled": False}}
SETTINGS = {
    "ids, detections + maps": ("known", True, True),
    "ids, detections only": ("known", True, False),
    "no ids, detections + maps": ("nn", True, True),
    "no ids, maps only": ("nn", False, True),
}
SETTING_KEYS = dict(zip(["known", "known-detections", "nn", "nn-maps"], SETTINGS))
"""Short names of the settings for ``--settings``."""
COLUMNS = [
    ("dataset", "dataset", ""),
    ("setting", "setting", ""),
    ("robot", "robot", ""),
    ("anchor", "anchored", ""),
    ("ate_world", "ATE, robot 1's frame [m]", ".3f"),
    ("ate_aligned", "ATE aligned alone [m]", ".3f"),
    ("single_ate", "single-robot ATE [m]", ".3f"),
    ("batch_ate", "batch optimum ATE [m]", ".3f"),
    ("frame_nees", "start χ²₃", ".1f"),
    ("time", "run [s]", ".0f"),
]


def _rms(est: np.ndarray, truth: np.ndarray) -> float:
    e = np.linalg.norm(est[:, :2] - truth[:, :2], axis=1)
    e = e[np.isfinite(e)]
    return float(np.sqrt(np.mean(e**2)))


def single_robot_ates(dataset) -> list[float]:
    """ATE (no alignment) of each robot's own submap run with ids, started at its true start."""
    from submap_slam.runner import run

    out = []
    for data in dataset.robots:
        result = run("submap", data, {"local": {"association": {"mode": "known"}}})
        out.append(_rms(result.poses, data.truth.poses))
    return out


def measure(name: str, dataset, figure: Path, settings: list[str], report=lambda rows: None,
            references: bool = True) -> list[dict[str, Any]]:
    """The rows of ``dataset`` in each setting; ``report(rows)`` after each setting (partial
    results); without ``references`` no single-robot runs and no batch optimum."""
    from submap_slam.multirobot_runner import batch_optimum, evaluate_multirobot, plot_multirobot, run_multirobot

    t0 = time.perf_counter()
    single = single_robot_ates(dataset) if references else [math.nan] * dataset.num_robots
    if references:
        print(f"  {name}: single-robot runs {time.perf_counter() - t0:.0f} s: "
              + ", ".join(f"{a:.3f}" for a in single), flush=True)
    rows = []
    batch = None if references else [None] * dataset.num_robots
    for setting in settings:
        mode, detections, maps = SETTINGS[setting]
        config = {"front_end": {**FRONT, "local": {"association": {"mode": mode}}}, "use_detections": detections,
                  "use_maps": maps}
        result = run_multirobot(dataset, config)
        metrics = evaluate_multirobot(result, dataset)
        if batch is None or not rows:  # the first setting (ids given, all sources, by default)
            plot_multirobot(result, dataset, figure)
        if batch is None:
            t1 = time.perf_counter()
            batch, stats = batch_optimum(dataset, result)
            print(f"  {name}: batch optimum {time.perf_counter() - t1:.0f} s, ½χ² {stats['initial_error']:.4g} -> "
                  f"{stats['final_error']:.4g} in {stats['iterations']} iterations", flush=True)
        for r, (robot, row) in enumerate(metrics["robots"].items()):
            how = (f"{row['anchor_how']} at {row['anchor_time']:.1f} s" if row.get("anchor_how")
                   else "no")
            rows.append({"dataset": name, "setting": setting, "robot": robot, "anchor": how,
                         "ate_world": row.get("ate_world", math.nan), "ate_aligned": row["ate_aligned"],
                         "single_ate": single[r],
                         "batch_ate": _rms(batch[r], dataset.robots[r].truth.poses) if batch[r] is not None else math.nan,
                         "frame_nees": row.get("frame_nees", math.nan), "frame_error": row.get("frame_error"),
                         "frame_sigma": row.get("frame_sigma"), "time": math.nan})
        merged = metrics["merged"]
        rows.append({"dataset": name, "setting": setting, "robot": "merged",
                     "anchor": f"{merged['anchored']}/{merged['robots']}", "ate_world": merged.get("ate_world", math.nan),
                     "ate_aligned": math.nan, "single_ate": math.nan, "batch_ate": math.nan, "frame_nees": math.nan,
                     "time": result.total_time, "map_size": merged["map_size"],
                     "true_landmarks_seen": merged["true_landmarks_seen"], "landmark_rmse": merged["landmark_rmse"],
                     "diagnostics": result.diagnostics})
        print(f"  {name} / {setting}: {merged['anchored']}/{merged['robots']} anchored, ATE "
              f"{merged.get('ate_world', math.nan):.3f} m, {merged['map_size']} landmarks, {result.total_time:.0f} s",
              flush=True)
        report(rows)
    return rows


PARALLEL_COLUMNS = [
    ("dataset", "dataset", ""),
    ("setting", "setting", ""),
    ("anchors", "anchors (how, s)", ""),
    ("same_anchors", "same anchors", ""),
    ("max_pose_diff", "max |Δ pose|", ".1e"),
    ("ate_sequential", "ATE sequential [m]", ".6f"),
    ("ate_parallel", "ATE parallel [m]", ".6f"),
    ("time_sequential", "sequential [s]", ".1f"),
    ("time_parallel", "parallel [s]", ".1f"),
    ("speedup", "sequential / parallel", ".2f"),
]


def compare_parallel(name: str, dataset, settings: list[str]) -> list[dict[str, Any]]:
    """Each setting run with the front ends in this process and in one process per robot
    (``parallel_front_ends``): whether the results are the same, and the wall times."""
    from submap_slam.multirobot_runner import evaluate_multirobot, run_multirobot

    rows = []
    for setting in settings:
        mode, detections, maps = SETTINGS[setting]
        config = {"front_end": {**FRONT, "local": {"association": {"mode": mode}}}, "use_detections": detections,
                  "use_maps": maps}
        seq = run_multirobot(dataset, config)
        par = run_multirobot(dataset, {**config, "parallel_front_ends": True})
        anchors = [(t.anchor.how, t.anchor.time) if t.anchor else None for t in seq.robots]
        diff = max(float(np.nanmax(np.abs(a.poses - b.poses))) for a, b in zip(seq.robots, par.robots))
        same_map = (np.array_equal(seq.landmarks.labels, par.landmarks.labels)
                    and np.array_equal(seq.landmarks.xy, par.landmarks.xy))
        t0 = dataset.robots[0].start_time
        rows.append({"dataset": name, "setting": setting,
                     "anchors": ", ".join(f"{how} {t - t0:.1f}" if how else "–" for how, t in
                                          (a or (None, 0.0) for a in anchors)),
                     "same_anchors": "yes" if anchors == [(t.anchor.how, t.anchor.time) if t.anchor else None
                                                          for t in par.robots] else "no",
                     "max_pose_diff": diff, "same_map": same_map,
                     "ate_sequential": evaluate_multirobot(seq, dataset)["merged"].get("ate_world", math.nan),
                     "ate_parallel": evaluate_multirobot(par, dataset)["merged"].get("ate_world", math.nan),
                     "time_sequential": seq.total_time, "time_parallel": par.total_time,
                     "speedup": seq.total_time / par.total_time})
        print(f"  {name} / {setting}: max |Δ pose| {diff:.1e}, same map {same_map}, {seq.total_time:.1f} s "
              f"sequential, {par.total_time:.1f} s parallel", flush=True)
    return rows


def main(argv: list[str] | None = None) -> int:
    parser = benchmark_parser(__doc__, __file__, f"MRCLAM first {QUICK_DURATION:.0f} s, {QUICK_SIM_STEPS} simulated steps")
    parser.add_argument("--duration", type=float, metavar="SECONDS",
                        help=f"MRCLAM seconds per robot {default_text(DURATION, QUICK_DURATION)}")
    parser.add_argument("--sim-steps", type=int, metavar="N",
                        help=f"steps per simulated robot {default_text(SIM_STEPS, QUICK_SIM_STEPS)}")
    parser.add_argument("--seed", type=int, default=0, help=f"simulation seed {default_text(0)}")
    parser.add_argument("--settings", nargs="+", choices=list(SETTING_KEYS), default=list(SETTING_KEYS),
                        help="settings to run, in this order (the batch optimum starts from the first one's "
                             f"solution) {default_text(list(SETTING_KEYS))}")
    parser.add_argument("--datasets", nargs="+", choices=["sim", "mrclam"], default=["sim", "mrclam"],
                        help=f"worlds to run {default_text(['sim', 'mrclam'])}")
    parser.add_argument("--name", default="multirobot",
                        help="stem of the output files (NAME.md, NAME.json, NAME_sim.png, NAME_mrclam.png) "
                             f"{default_text('multirobot')}")
    parser.add_argument("--no-references", action="store_true",
                        help="no single-robot runs and no batch optimum (their columns empty)")
    parser.add_argument("--parallel-check", action="store_true",
                        help="instead: each setting with the front ends in this process and in one process per "
                             "robot; the difference and the wall times (NAME.md, NAME.json)")
    args = parser.parse_args(argv)
    settings = [SETTING_KEYS[k] for k in args.settings]
    duration = args.duration or (QUICK_DURATION if args.quick else DURATION)
    sim_steps = args.sim_steps or (QUICK_SIM_STEPS if args.quick else SIM_STEPS)

    from submap_slam.datasets.multirobot_sim import MultiRobotWorldConfig, simulate_multirobot
    from submap_slam.multirobot_runner import load_multirobot
    from submap_slam.reporting.tables import markdown_table

    out: Path = args.out
    out.mkdir(parents=True, exist_ok=True)
    info = machine_info(gtsam=True)
    t_start = time.perf_counter()
    print(f"multi-robot benchmark: MRCLAM 1 first {duration:.0f} s, simulated world {sim_steps} steps, seed {args.seed}",
          flush=True)
    def write(rows: list[dict[str, Any]], final: bool) -> tuple[str, str]:
        wall = time.perf_counter() - t_start
        table = markdown_table(rows, COLUMNS)
        merged = [r for r in rows if r["robot"] == "merged"]
        maps = markdown_table(merged, [("dataset", "dataset", ""), ("setting", "setting", ""),
                                       ("anchor", "robots anchored", ""), ("ate_world", "ATE all robots [m]", ".3f"),
                                       ("map_size", "landmarks in map", "d"), ("true_landmarks_seen", "true seen", "d"),
                                       ("landmark_rmse", "landmark RMSE [m]", ".3f"), ("time", "run [s]", ".0f")])
        text = "\n\n".join([
            "# Multi-robot submap SLAM" + ("" if final else " (partial: the run is not over)"),
            f"`python benchmarks/multirobot.py {' '.join(sys.argv[1:] if argv is None else argv)}`".replace(" `", "`")
            + f": MRCLAM dataset 1 (all five robots, first {duration:.0f} s) and/or the simulated three-robot world "
            f"(`msim:default`, {sim_steps} steps, seed {args.seed}): {', '.join(args.datasets)}. Every ATE is the RMS "
            "position error in the first robot's frame without alignment (the first robot starts at its true pose; the "
            "others' starts are unknown to the multi-robot runs), except 'aligned alone'. Single-robot runs know their "
            "start. Start χ²₃: the recovered start against its marginal covariance (χ²₃ 0.999 quantile 16.3). Wall "
            f"time {wall:.0f} s; {versions_text(info)}.",
            "## Per robot", table, "## Merged", maps,
            "MRCLAM landmark RMSE includes landmarks 11 and 17, whose surveyed positions are swapped in the files "
            "(submap_slam/datasets/mrclam.py).",
        ])
        (out / f"{args.name}.md").write_text(text + "\n")
        write_json(out / f"{args.name}.json", {"duration": duration, "sim_steps": sim_steps, "seed": args.seed,
                                               "settings": settings, "datasets": args.datasets, "final": final,
                                               "wall_time": wall, "machine": info, "rows": rows})
        return table, maps

    if args.parallel_check:
        return parallel_check(args, argv, duration, sim_steps, settings)
    rows: list[dict[str, Any]] = []
    if "sim" in args.datasets:
        sim = simulate_multirobot(MultiRobotWorldConfig(n_steps=sim_steps), args.seed)
        rows += measure("simulated, 3 robots", sim, out / f"{args.name}_sim.png", settings,
                        lambda new: write(rows + new, False), not args.no_references)
    if "mrclam" in args.datasets:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # the loader's known notes on dataset 1 (docs/datasets.md)
            mrclam = load_multirobot("mrclam:mrclam/MRCLAM_Dataset1", 0, {"max_duration": duration})
        rows += measure(f"MRCLAM 1, first {duration:.0f} s", mrclam, out / f"{args.name}_mrclam.png", settings,
                        lambda new: write(rows + new, False), not args.no_references)
    table, maps = write(rows, True)
    print(table)
    print(maps)
    print(f"wrote {out / args.name}.md, .json, figures")
    return 0


def parallel_check(args, argv, duration: float, sim_steps: int, settings: list[str]) -> int:
    from submap_slam.datasets.multirobot_sim import MultiRobotWorldConfig, simulate_multirobot
    from submap_slam.multirobot_runner import load_multirobot
    from submap_slam.reporting.tables import markdown_table

    info = machine_info(gtsam=True)
    t_start = time.perf_counter()
    rows = []
    if "sim" in args.datasets:
        sim = simulate_multirobot(MultiRobotWorldConfig(n_steps=sim_steps), args.seed)
        rows += compare_parallel("simulated, 3 robots", sim, settings)
    if "mrclam" in args.datasets:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # the loader's known notes on dataset 1 (docs/datasets.md)
            mrclam = load_multirobot("mrclam:mrclam/MRCLAM_Dataset1", 0, {"max_duration": duration})
        rows += compare_parallel(f"MRCLAM 1, first {duration:.0f} s", mrclam, settings)
    wall = time.perf_counter() - t_start
    table = markdown_table(rows, PARALLEL_COLUMNS)
    text = "\n\n".join([
        "# Multi-robot submap SLAM: front ends in parallel",
        f"`python benchmarks/multirobot.py {' '.join(sys.argv[1:] if argv is None else argv)}`".replace(" `", "`")
        + ": each setting run twice, the robots' front ends in the main process (the default) and each in a "
        "process of its own (`parallel_front_ends = true`, the global graph in the main process). max |Δ pose|: "
        "largest difference of any pose coordinate over every robot's trajectory; 0 means the same floating-point "
        "numbers. Times are wall times of the whole run (the workers' start included), one BLAS thread per process, "
        f"on a shared machine ({info.get('cpu_count', '?')} cores, load average {', '.join(f'{x:.1f}' for x in info['load_average_start'])} at the start). "
        f"Wall time {wall:.0f} s; {versions_text(info)}.",
        table,
    ])
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / f"{args.name}.md").write_text(text + "\n")
    write_json(args.out / f"{args.name}.json", {"duration": duration, "sim_steps": sim_steps, "seed": args.seed,
                                                "settings": settings, "datasets": args.datasets, "wall_time": wall,
                                                "machine": info, "rows": rows})
    print(table)
    print(f"wrote {args.out / args.name}.md, .json")
    return 0


if __name__ == "__main__":
    sys.exit(main())
