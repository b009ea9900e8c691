#!/usr/bin/env python
"""Scan feature extractors on simulated scans with truth, and SLAM on the ACFR car park from raw scans.

Part 1, simulated: ``--scans`` random rooms (``laser_sim.room_world``: a 20 m square room, four
boxes, eight poles, six reflectors; seeds 0, 1, …), one scan each (361 beams over 180°, σ = 1 cm,
2 % dropouts, 30 m) from a random pose near the centre. Each line extractor (split-and-merge,
incremental, RANSAC, Hough; ``features.LineConfig`` defaults with σ = 1 cm) is scored in the manner
of Nguyen et al. (2005): *TruePos* = walls seen (≥ ``min_points`` beams) that got a correct line /
walls seen; *FalsePos* = extracted lines that are not correct / lines extracted (a line is correct
when most of its beams hit one seen wall and it is within 0.1 m and 3° of it); precision = the
standard deviations of Δρ and Δα of the correct lines; the consistency of each line's (ρ, α)
covariance (the laser's σ = 1 cm, no angle noise): mean NEES and share above χ²₂'s 95 % quantile;
time per scan. The point extractors
(reflectors from intensity; poles, against the poles and the reflectors' posts seen by ≥ 2 beams,
the extractor's ``min_points``) get recall, precision (mutual nearest neighbours within 0.3 m),
centre and diameter errors.

Part 2, the car park (``carpark``, the shared ``carpark/``): ``ekf`` and ``submap`` with
nearest-neighbour association on the detections of each point extractor (reflectors, poles); the
path against the GPS (``evaluate``'s ``ate_reference``, RMSE after SE(2) alignment, and median),
the map against the 15 surveyed beacons (``carpark.score_beacons``: moved by the GPS alignment,
paired as mutual nearest neighbours within 2 m, RMS before and after the pairs' own alignment);
and the line extractors' time and line count per real scan. A figure shows a simulated scan with its
features, a car-park scan with its lines and reflectors, and the car-park maps with the walls
(lines placed by the estimated poses).

Run from the repository root::

    python benchmarks/features.py            # full run, a few minutes
    python benchmarks/features.py --quick    # smoke run, under a minute

Outputs (``--out``, default ``benchmarks/results``): ``features.md``, ``features.json``,
``features.png`` (``features_quick.*`` with ``--quick``).
"""

from __future__ import annotations

import math
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

from submap_slam.bench import (
    benchmark_parser,
    cpus_line,
    default_text,
    load_average,
    load_text,
    machine_info,
    versions_text,
    write_json,
)
from submap_slam.reporting.tables import markdown_table

SCANS, QUICK_SCANS = 100, 10
CARPARK_RUNS = (("ekf", "reflectors"), ("submap", "reflectors"), ("ekf", "poles"), ("submap", "poles"))
QUICK_CARPARK_RUNS = (("ekf", "reflectors"),)
QUICK_CARPARK_SCANS = 60  # real scans timed by the line extractors with --quick
NEES_95 = 5.991  # the 95 % quantile of χ²₂
LASER = {"sigma_range": 0.01, "dropout": 0.02}
LINES = {"sigma_range": 0.01, "sigma_angle": 0.0}  # the simulated laser's noise

LINE_COLUMNS = [
    ("extractor", "extractor", ""),
    ("true_pos", "TruePos", ".3f"),
    ("false_pos", "FalsePos", ".3f"),
    ("sd_rho_mm", "σ Δρ [mm]", ".1f"),
    ("sd_alpha_deg", "σ Δα [°]", ".3f"),
    ("mean_nees", "mean NEES (χ²₂: 2)", ".2f"),
    ("nees_above_95", "NEES > χ²₂ 95 %", ".3f"),
    ("ms_per_scan", "time/scan [ms]", ".2f"),
    ("walls", "walls seen", "d"),
    ("lines", "lines", "d"),
]
POINT_COLUMNS = [
    ("extractor", "extractor", ""),
    ("recall", "recall", ".3f"),
    ("precision", "precision", ".3f"),
    ("median_error_cm", "median centre error [cm]", ".1f"),
    ("rms_error_cm", "RMS centre error [cm]", ".1f"),
    ("median_diameter_error_cm", "median diameter error [cm]", ".1f"),
    ("ms_per_scan", "time/scan [ms]", ".2f"),
    ("true", "objects seen", "d"),
    ("extracted", "extracted", "d"),
]
CARPARK_COLUMNS = [
    ("method", "method", ""),
    ("extractor", "extractor", ""),
    ("beacons_matched", "beacons matched", "d"),
    ("beacon_rms_aligned", "beacon RMS, own alignment [m]", ".3f"),
    ("beacon_median_aligned", "beacon median, own alignment [m]", ".3f"),
    ("beacon_rms_gps", "beacon RMS, GPS alignment [m]", ".3f"),
    ("landmarks", "landmarks", "d"),
    ("ate_gps", "ATE vs GPS [m]", ".3f"),
    ("ate_gps_median", "median vs GPS [m]", ".3f"),
    ("detections", "detections", "d"),
    ("total_time_s", "run [s]", ".1f"),
]
CARPARK_LINE_COLUMNS = [
    ("extractor", "extractor", ""),
    ("lines_per_scan", "lines/scan", ".2f"),
    ("ms_per_scan", "time/scan [ms]", ".2f"),
]


# --------------------------------------------------------------------------- simulated scans


def simulated_scans(n: int):
    """``n`` (world, scan) pairs, seeds 0..n-1."""
    from submap_slam.datasets.laser_sim import LaserConfig, room_world, simulate_scan

    out = []
    for seed in range(n):
        rng = np.random.default_rng(seed)
        world = room_world(rng)
        pose = np.array([*rng.uniform(-1, 1, 2), rng.uniform(-math.pi, math.pi)])
        out.append((world, simulate_scan(world, pose, LaserConfig(**LASER), rng)))
    return out


def _timed(fn, *args):
    t0 = time.perf_counter()
    out = fn(*args)
    return out, time.perf_counter() - t0


def score_line_extractors(scans) -> list[dict[str, Any]]:
    from submap_slam.datasets.laser_sim import score_lines
    from submap_slam.features import LINE_EXTRACTORS, LineConfig

    config = LineConfig(**LINES)
    rows = []
    for name, extract in LINE_EXTRACTORS.items():
        walls = found = extracted = correct = 0
        d_rho, d_alpha, nees, times = [], [], [], []
        for world, scan in scans:
            lines, dt = _timed(extract, scan.ranges, scan.angles, config)
            s = score_lines(lines, scan, world, config.min_points)
            walls, found, extracted, correct = walls + s.walls, found + s.found, extracted + s.extracted, correct + s.correct
            d_rho += s.d_rho.tolist()
            d_alpha += s.d_alpha.tolist()
            nees += s.nees.tolist()
            times.append(dt)
        rows.append({"mean_nees": float(np.mean(nees)), "nees_above_95": float(np.mean(np.array(nees) > NEES_95)),
                     "extractor": name, "true_pos": found / walls, "false_pos": 1 - correct / max(extracted, 1),
                     "sd_rho_mm": 1e3 * float(np.std(d_rho)), "sd_alpha_deg": math.degrees(float(np.std(d_alpha))),
                     "mean_rho_mm": 1e3 * float(np.mean(d_rho)), "ms_per_scan": 1e3 * float(np.median(times)),
                     "ms_per_scan_mean": 1e3 * float(np.mean(times)), "walls": walls, "lines": extracted,
                     "correct": correct})
    return rows


def score_point_extractors(scans) -> list[dict[str, Any]]:
    from submap_slam.datasets.laser_sim import (
        POLE,
        REFLECTOR,
        score_points,
        true_points,
    )
    from submap_slam.features import extract_poles, extract_reflectors

    cases = {"reflectors": ((REFLECTOR,), 1, lambda s: extract_reflectors(s.ranges, s.angles, s.intensity)),
             "poles": ((POLE, REFLECTOR), 2, lambda s: extract_poles(s.ranges, s.angles))}
    rows = []
    for name, (kinds, min_points, extract) in cases.items():
        true = extracted = matched = 0
        errors, diameters, times = [], [], []
        for world, scan in scans:
            centres, diam = true_points(scan, world, kinds, min_points)
            features, dt = _timed(extract, scan)
            s = score_points(features, centres, diam)
            true, extracted, matched = true + s.true, extracted + s.extracted, matched + s.matched
            errors += s.position_error.tolist()
            diameters += s.diameter_error.tolist()
            times.append(dt)
        rows.append({"extractor": name, "recall": matched / true, "precision": matched / max(extracted, 1),
                     "median_error_cm": 100 * float(np.median(errors)),
                     "rms_error_cm": 100 * float(np.sqrt(np.mean(np.square(errors)))),
                     "median_diameter_error_cm": 100 * float(np.median(diameters)),
                     "ms_per_scan": 1e3 * float(np.median(times)), "true": true, "extracted": extracted,
                     "matched": matched})
    return rows


# --------------------------------------------------------------------------- the car park


def nn_config(method: str) -> dict[str, Any]:
    """The estimator options of ``method`` with nearest-neighbour association (where its
    ``association_path`` says the mode lives)."""
    from submap_slam.estimators import estimator_class

    *parents, last = estimator_class(method).association_path
    config: dict[str, Any] = {}
    node = config
    for name in parents:
        node = node.setdefault(name, {})
    node[last] = {"mode": "nn"}
    return config


def carpark_runs(runs) -> tuple[list[dict[str, Any]], dict[str, Any]]:
    """The car-park SLAM rows, and what the figure needs (the datasets and results by run)."""
    from submap_slam.datasets import load_dataset
    from submap_slam.datasets.carpark import score_beacons
    from submap_slam.evaluation import evaluate
    from submap_slam.evaluation.metrics import reference_ate
    from submap_slam.runner import run

    datasets, rows, kept = {}, [], {}
    for method, extractor in runs:
        if extractor not in datasets:
            datasets[extractor] = load_dataset("carpark", options={"extractor": extractor})
        ds = datasets[extractor]
        result = run(method, ds, nn_config(method))
        m = evaluate(result, ds)
        gps = reference_ate(result.times, result.poses, ds.reference.times, ds.reference.xy)
        b = score_beacons(result.landmarks.xy, ds.beacons, gps.alignment)
        rows.append({"method": method, "extractor": extractor, "beacons_matched": b["matched"],
                     "beacon_rms_aligned": b["rms_aligned"], "beacon_median_aligned": b["median_aligned"],
                     "beacon_rms_gps": b["rms_gps_aligned"],
                     "landmarks": m["landmarks"], "ate_gps": m["ate_reference"],
                     "ate_gps_median": m["ate_reference_median"], "ate_gps_max": m["ate_reference_max"],
                     "detections": ds.num_observations, "total_time_s": m["total_time"]})
        kept[(method, extractor)] = (ds, result, gps.alignment)
        print(f"carpark {method} nn {extractor}: beacons {b['matched']}/15, RMS {b['rms_aligned']:.3f} m, "
              f"GPS {m['ate_reference']:.3f} m", file=sys.stderr)
    return rows, kept


def carpark_lines(max_scans: int | None) -> list[dict[str, Any]]:
    from submap_slam.datasets import find_data
    from submap_slam.datasets.carpark import BEAM_ANGLES, read_carpark
    from submap_slam.features import LINE_EXTRACTORS, LineConfig

    log = read_carpark(find_data("carpark", "car-park folder"))
    scans = log.ranges[:max_scans]
    config = LineConfig()
    rows = []
    for name, extract in LINE_EXTRACTORS.items():
        counts, times = [], []
        for r in scans:
            lines, dt = _timed(extract, r, BEAM_ANGLES, config)
            counts.append(len(lines))
            times.append(dt)
        rows.append({"extractor": name, "lines_per_scan": float(np.mean(counts)),
                     "ms_per_scan": 1e3 * float(np.median(times)), "scans": len(scans)})
    return rows


# --------------------------------------------------------------------------- figure


def plot(path: Path, scans, kept) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from submap_slam.datasets import find_data
    from submap_slam.datasets.carpark import BEAM_ANGLES, read_carpark
    from submap_slam.features import (
        LineConfig,
        extract_poles,
        extract_reflectors,
        split_and_merge,
    )
    from submap_slam.geometry import compose, transform_points

    fig, axes = plt.subplots(1, 3, figsize=(18, 6.2))
    # (a) a simulated scan
    world, scan = scans[0]
    ax = axes[0]
    for w in world.walls:
        ax.plot(w[:, 0], w[:, 1], color="0.75", lw=3, zorder=0)
    for c in world.poles:
        ax.add_patch(plt.Circle(c[:2], c[2], color="0.6"))
    for c in world.reflectors:
        ax.add_patch(plt.Circle(c[:2], c[2], color="gold"))
    hit = scan.ranges < 30
    pts = transform_points(scan.pose, np.column_stack([scan.ranges * np.cos(scan.angles), scan.ranges * np.sin(scan.angles)])[hit])
    ax.plot(pts[:, 0], pts[:, 1], ".", ms=2, color="k", label="scan")
    lines = split_and_merge(scan.ranges, scan.angles, LineConfig(**LINES))
    for i, e in enumerate(lines.endpoints):
        e = transform_points(scan.pose, e)
        ax.plot(e[:, 0], e[:, 1], color="C0", lw=1.5, label="split-and-merge lines" if i == 0 else None)
    poles = extract_poles(scan.ranges, scan.angles)
    p = transform_points(scan.pose, poles.xy)
    ax.plot(p[:, 0], p[:, 1], "o", mfc="none", color="C3", ms=8, label="poles")
    refl = transform_points(scan.pose, extract_reflectors(scan.ranges, scan.angles, scan.intensity).xy)
    ax.plot(refl[:, 0], refl[:, 1], "x", color="C2", ms=8, label="reflectors")
    ax.plot(*scan.pose[:2], "^", color="k")
    ax.set_title("(a) simulated room, one scan (σ 1 cm, 2 % dropouts)")
    ax.set_aspect("equal")
    ax.legend(loc="upper right", fontsize=8)

    # (b) a car-park scan
    log = read_carpark(find_data("carpark", "car-park folder"))
    i = 200
    r = log.ranges[i]
    hit = r < 30
    ax = axes[1]
    xy = np.column_stack([r * np.cos(BEAM_ANGLES), r * np.sin(BEAM_ANGLES)])
    ax.plot(xy[hit, 1], xy[hit, 0], ".", ms=3, color="k", label="scan (30 m)")
    lines = split_and_merge(r, BEAM_ANGLES)
    for k, e in enumerate(lines.endpoints):
        ax.plot(e[:, 1], e[:, 0], color="C0", lw=1.5, label="split-and-merge lines" if k == 0 else None)
    refl = extract_reflectors(r, BEAM_ANGLES, log.intensity[i]).xy
    ax.plot(refl[:, 1], refl[:, 0], "x", color="C2", ms=10, mew=2, label="reflectors (beacons)")
    pl = extract_poles(r, BEAM_ANGLES).xy
    ax.plot(pl[:, 1], pl[:, 0], "o", mfc="none", color="C3", ms=8, label="poles")
    ax.invert_xaxis()
    ax.set_xlabel("left [m]")
    ax.set_ylabel("ahead [m]")
    ax.set_title(f"(b) car park, scan {i} (laser frame)")
    ax.set_aspect("equal")
    ax.legend(loc="lower left", fontsize=8)

    # (c) the maps
    ax = axes[2]
    first = next(iter(kept.values()))[0]
    ax.plot(first.reference.xy[:, 0], first.reference.xy[:, 1], color="0.6", lw=1, label="GPS")
    ax.plot(first.beacons[:, 0], first.beacons[:, 1], "*", color="k", ms=12, label="surveyed beacons")
    for n, ((method, extractor), (ds, result, align)) in enumerate(kept.items()):
        if extractor != "reflectors":
            continue
        path_xy = transform_points(align, result.poses[:, :2])
        ax.plot(path_xy[:, 0], path_xy[:, 1], color=f"C{n}", lw=1, label=f"{method} nn path")
        lm = transform_points(align, result.landmarks.xy)
        ax.plot(lm[:, 0], lm[:, 1], "+", color=f"C{n}", ms=9, mew=1.5, label=f"{method} nn map")
        if method == "ekf" and ds.scan_lines:
            idx = np.clip(np.searchsorted(result.times, ds.scan_times), 0, len(result.times) - 1)
            for k in range(0, len(ds.scan_lines), 3):
                pose = compose(align, result.poses[idx[k]])
                for e in ds.scan_lines[k].endpoints:
                    e = transform_points(pose, e)
                    ax.plot(e[:, 0], e[:, 1], color="C7", lw=0.4, alpha=0.5)
            ax.plot([], [], color="C7", lw=0.8, label="walls (lines of every 3rd scan, ekf poses)")
    ax.set_title("(c) car park: reflector maps, GPS frame")
    ax.set_aspect("equal")
    ax.legend(loc="upper left", fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


# --------------------------------------------------------------------------- main


def write_markdown(path: Path, quick: bool, line_rows, point_rows, car_rows, car_line_rows, info, wall: float,
                   n_scans: int, stem: str) -> None:
    text = [
        "# Scan feature extraction and the car park from raw scans",
        "",
        f"`python benchmarks/features.py{' --quick' if quick else ''}` (see its docstring for the set-up).",
        "",
        f"## Line extractors on {n_scans} simulated scans (Nguyen et al. 2005 metrics)",
        "",
        markdown_table(line_rows, LINE_COLUMNS),
        "",
        "TruePos: walls seen (≥ 8 beams) with a correct line / walls seen; FalsePos: lines not correct / lines "
        "extracted; σ Δρ, σ Δα: spread of the correct lines' errors; NEES: (Δρ, Δα) under the line's covariance "
        "(consistent: mean 2, 5 % above 5.99); time: median per scan (one core shared "
        "with other processes: compare ratios).",
        "",
        f"## Point extractors on the same {n_scans} scans",
        "",
        markdown_table(point_rows, POINT_COLUMNS),
        "",
        "Reflectors: against the reflectors hit by ≥ 1 beam (the range is the face's, 5 cm before the centre, "
        "`ReflectorConfig.radius = 0`); poles: against the poles and reflector posts hit by ≥ 2 beams.",
        "",
        "## Car park (ACFR), SLAM from raw scans, nearest-neighbour association",
        "",
        markdown_table(car_rows, CARPARK_COLUMNS),
        "",
        "Beacon RMS: landmarks moved by the GPS alignment, paired with the 15 beacons as mutual nearest "
        "neighbours within 2 m; *own alignment* re-aligns the pairs (SE(2)). ATE vs GPS: RMSE over every fix "
        "after SE(2) alignment (`evaluate`'s `ate_reference`).",
        "",
        "## Line extractors on the car park's scans",
        "",
        markdown_table(car_line_rows, CARPARK_LINE_COLUMNS),
        "",
        f"![figure]({stem}.png)",
        "",
        "## Machine",
        "",
        cpus_line(info),
        f"- {versions_text(info)}",
        f"- load average (1, 5, 15 min) {load_text(info)}",
        f"- total wall time: {wall:.0f} s",
        "",
    ]
    path.write_text("\n".join(text))


def main(argv: list[str] | None = None) -> None:
    parser = benchmark_parser(__doc__, __file__, f"{QUICK_SCANS} simulated scans, ekf on the car park")
    parser.add_argument("--scans", type=int, default=None,
                        help=f"simulated scans {default_text(SCANS, QUICK_SCANS)}")
    args = parser.parse_args(argv)
    t0 = time.perf_counter()
    info = machine_info()
    n = args.scans or (QUICK_SCANS if args.quick else SCANS)
    scans = simulated_scans(n)
    line_rows = score_line_extractors(scans)
    point_rows = score_point_extractors(scans)
    car_rows, kept = carpark_runs(QUICK_CARPARK_RUNS if args.quick else CARPARK_RUNS)
    car_line_rows = carpark_lines(QUICK_CARPARK_SCANS if args.quick else None)
    info["load_average_end"] = load_average()
    wall = time.perf_counter() - t0
    out = args.out
    out.mkdir(parents=True, exist_ok=True)
    stem = "features_quick" if args.quick else "features"
    write_json(out / f"{stem}.json", {"quick": args.quick, "scans": n, "laser": LASER, "lines_config": LINES,
                                      "line_extractors": line_rows, "point_extractors": point_rows,
                                      "carpark": car_rows, "carpark_lines": car_line_rows, "machine": info,
                                      "wall_s": wall}, indent=1)
    plot(out / f"{stem}.png", scans, kept)
    write_markdown(out / f"{stem}.md", args.quick, line_rows, point_rows, car_rows, car_line_rows, info, wall, n, stem)
    print((out / f"{stem}.md").read_text())


if __name__ == "__main__":
    main()
