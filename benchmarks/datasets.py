#!/usr/bin/env python
"""Every method on every real dataset: accuracy, consistency, map size, loop closures and time.

The datasets are read from :func:`submap_slam.datasets.data_dir` (``$SUBMAP_SLAM_DATA``, default
``../shared/datasets``; see that folder's README for where they come from). Each run is
``runner.run(method, dataset, config)`` then ``evaluation.evaluate(result, dataset)``, in a fresh
subprocess of this script (its own memory high-water mark; killed after ``--timeout``), one
after the other:

==========================  =======================================  ========================================================
dataset                     spec                                     methods (association)
==========================  =======================================  ========================================================
Victoria Park, iSAM text    ``isam:victoria_park/victoriaPark.txt``  odometry, ekf, submap, dc, fastslam2, isam2, batch (ids)
Victoria Park, raw + GPS    ``vp``                                   odometry, ekf, submap, dc, fastslam2 (nn)
MRCLAM dataset 1, robot N   ``mrclam:mrclam/MRCLAM_Dataset1#N``      odometry, ekf, submap, dc, fastslam2, batch (ids)
I-SLSJF 535 and 8240 steps  ``islsjf:islsjf/535_data_5_local_maps``  odometry, ekf, submap, dc, fastslam2, isam2, batch (ids)
DLR (g2o)                   ``g2o:dlr/dlr.g2o``                      odometry, ekf, submap, dc, fastslam2, isam2, batch (ids)
==========================  =======================================  ========================================================

Every method runs with its default configuration except: the association mode (``known``: the
dataset's landmark ids, the default; ``nn`` on the raw Victoria Park logs, which have no ids, where
the submap method must find its loop closures itself) and, on MRCLAM, two settings: submaps
closed after 250 steps too (``closing.max_steps``; 5 s of the 50 Hz log): its 15 landmarks never
fill a default submap (30 landmarks), so the whole 75,000-step run would be one submap, whose
path smoothing inverts a dense information matrix of 3 × its steps; and ``batch`` started from an
iSAM2 pass (``initialisation="isam2"``): from dead reckoning LM stops at its 100 iterations far
from the optimum (robot 1: ½χ² 59,895 against 2,675, 127 s), after which the default ``auto``
runs this same iSAM2 pass anyway. The tables' notes repeat this. ``batch`` and ``isam2`` need
landmark ids: they do not run on the raw Victoria Park logs. ``isam2`` (one update per step) does
not run on MRCLAM: 75,000 steps a robot take minutes each (iSAM2's pass at 10 steps an update, as
the batch start, already takes ~110 s). ``odometry`` (dead reckoning) is the floor every method must beat. ``dc`` is Divide and Conquer SLAM over
the submap method's local maps (on MRCLAM with the same 250-step closing); ``fastslam2`` is FastSLAM 2.0
with 100 particles (its reported covariance is the particle spread: optimistic).

Reported per run (``evaluation.evaluate``): ATE (m, SE(2)-aligned RMSE against the truth, where there is
one), ATE against the GPS for the raw Victoria Park logs (RMSE over all fixes and median, after
alignment at the fix times), distance to the batch optimum (the ATE of the method's trajectory
against the batch solution's: the accuracy ceiling of DESIGN.md where there is no truth),
landmark RMSE (by true id, same alignment), mean robot NEES (χ²₃: 3 when consistent) and landmark
NEES (χ²₂: 2), landmarks in the map, loop closures accepted and submaps (``submap``,
diagnostics), total time (steps + finalize), median and worst step time, peak RSS. A failed or
killed run is a row with its status, not the end of the script.

Run from the repository root::

    python benchmarks/datasets.py                  # full run, ~20-30 min on 2 cores
    python benchmarks/datasets.py --quick          # smoke run on truncated datasets, < 3 min
    python benchmarks/datasets.py --only vp dlr    # some datasets only (keys: see --help)

The two Victoria Park runs of ``submap`` (iSAM file with ids, raw logs without) share no time
base and no landmark ids; their maps are compared instead (a section of ``datasets.md``): paired
one-to-one by CCDA under a loose prior on the frame offset, then the pairs' distances.

Outputs (``--out``, default ``benchmarks/results``): ``datasets.md`` (a table per dataset),
``datasets.json`` (every number, the settings, the machine) and ``victoria_park.png``: the raw
Victoria Park map of the submap method (``nn``) with its submap frames, loop-closure edges and
the GPS fixes moved into the map's frame by the alignment of the GPS error.
"""

from __future__ import annotations

import json
import math
import sys
import tempfile
import time
import traceback
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from submap_slam.bench import (add_child_options, benchmark_parser, cpus_line, default_text, first_steps, fmt_load,
                               load_average, load_text, machine_info, peak_rss_mb, run_child, serve_child,
                               strip_folder, versions_text, write_json)

KNOWN_EKF = {"association": {"mode": "known"}}
KNOWN_SUBMAP = {"local": {"association": {"mode": "known"}}}
NN_EKF = {"association": {"mode": "nn"}}
NN_SUBMAP = {"local": {"association": {"mode": "nn"}}}
MRCLAM_CLOSING = {"closing": {"max_steps": 250}}
MRCLAM_ROBOTS = (1, 2, 3, 4, 5)
DEFAULT_TIMEOUT = 900.0


@dataclass(frozen=True)
class Method:
    """One run on a dataset: a label for the table, the registry name and its configuration."""

    label: str
    method: str
    config: dict[str, Any] = field(default_factory=dict)
    note: str | None = None

    @property
    def association(self) -> str | None:
        """The association mode of the run: the config's, ``known`` for the solvers that read the
        landmark ids (no choice), ``None`` for dead reckoning."""
        if self.method == "odometry":
            return None
        node = self.config.get("local", {}) if self.method in ("submap", "dc") else self.config  # both build local EKF maps
        return node.get("association", {}).get("mode", "known")


@dataclass(frozen=True)
class Entry:
    """One dataset of the benchmark.

    Attributes:
        key: short name (``--only``, file names).
        title: heading of its table.
        spec: ``KIND:PATH`` with the path relative to the data folder.
        methods: the runs, in table order; ``batch`` (if present) runs first, as the others are
            compared with its trajectory.
        quick_options: loader options of ``--quick`` (e.g. ``max_duration``); the full run uses the defaults.
        quick_steps: ``--quick`` keeps only the first this many steps (loaders without an option for it).
        notes: stated under the table.
        timestamps: the files have times (graph files have none: the loaders number the steps 1 s apart).
    """

    key: str
    title: str
    spec: str
    methods: tuple[Method, ...]
    quick_options: dict[str, Any] = field(default_factory=dict)
    quick_steps: int | None = None
    notes: tuple[str, ...] = ()
    timestamps: bool = True


ODOMETRY = Method("odometry", "odometry")
BATCH = Method("batch", "batch")
ISAM2 = Method("isam2", "isam2")
DC = Method("dc", "dc", KNOWN_SUBMAP)
FASTSLAM = Method("fastslam2", "fastslam2", {"association": {"mode": "known"}, "particles": 100}, note="100 particles")
KNOWN_METHODS = (ODOMETRY, Method("ekf", "ekf", KNOWN_EKF), Method("submap", "submap", KNOWN_SUBMAP), DC, FASTSLAM,
                 ISAM2, BATCH)


def _mrclam(robot: int) -> Entry:
    submap = Method("submap", "submap", {**KNOWN_SUBMAP, **MRCLAM_CLOSING}, note="closing.max_steps = 250")
    batch = Method("batch", "batch", {"initialisation": "isam2"}, note="initialisation = isam2")
    dc = Method("dc", "dc", {**KNOWN_SUBMAP, **MRCLAM_CLOSING}, note="closing.max_steps = 250")
    methods = (ODOMETRY, Method("ekf", "ekf", KNOWN_EKF), submap, dc, FASTSLAM, batch)
    notes = ("`submap`: submaps also closed after 250 steps (`closing.max_steps`, 5 s of the 50 Hz log; default "
             "only `max_landmarks = 30`): the 15 landmarks of the arena never fill a default submap, and one "
             "75,000-step submap is out of reach of the path smoothing (a dense information matrix of 3 × its steps).",
             "Landmark RMSE and NEES are dominated by landmarks 11 and 17, whose surveyed positions look swapped "
             "(the loader's warning below): every method puts them ~6 m from their 'true' positions.",
             "`batch` starts from an iSAM2 pass (`initialisation = isam2`; default `auto`): from dead reckoning LM "
             "stops at 100 iterations far from the optimum (robot 1: ½χ² 59,895 against 2,675, 127 s), and `auto` "
             "then runs the same iSAM2 pass. `isam2` (one update per step, 75,000 steps) is not run: minutes a robot.")
    return Entry(f"mrclam{robot}", f"MRCLAM dataset 1, robot {robot}", f"mrclam:mrclam/MRCLAM_Dataset1#{robot}", methods,
                 quick_options={"max_duration": 60.0}, notes=notes)


ENTRIES: tuple[Entry, ...] = (
    Entry("vp_isam", "Victoria Park, iSAM text (landmark ids)", "isam:victoria_park/victoriaPark.txt", KNOWN_METHODS,
          quick_steps=1500, timestamps=False,
          notes=("No ground truth and no timestamps (no GPS comparison): *to batch* is the distance to the batch "
                 "optimum.",)),
    Entry("vp", "Victoria Park, raw logs (no landmark ids), against the GPS", "vp",
          (ODOMETRY, Method("ekf", "ekf", NN_EKF), Method("submap", "submap", NN_SUBMAP), Method("dc", "dc", NN_SUBMAP),
           Method("fastslam2", "fastslam2", {"association": {"mode": "nn"}, "particles": 100}, note="100 particles")),
          quick_options={"max_duration": 200.0},
          notes=("Unknown association: `ekf` and `submap` with `nn` (nearest neighbour in the local filters; between "
                 "submaps, CCDA with PCM). `batch` and `isam2` need landmark ids and do not run here.",
                 "*ATE vs GPS*: `evaluation.metrics.reference_ate` over every GPS fix inside the run (no outlier rejection; the "
                 "receiver jumps now and then, hence the median beside the RMSE), after SE(2) alignment.")),
    *(_mrclam(r) for r in MRCLAM_ROBOTS),
    Entry("islsjf535", "I-SLSJF world, 535 steps", "islsjf:islsjf/535_data_5_local_maps", KNOWN_METHODS),
    Entry("islsjf8240", "I-SLSJF world, 8240 steps", "islsjf:islsjf/8240_data_50_local_maps", KNOWN_METHODS,
          quick_steps=1500),
    Entry("dlr", "DLR Spatial Cognition (g2o)", "g2o:dlr/dlr.g2o", KNOWN_METHODS, quick_steps=800, timestamps=False,
          notes=("No ground truth: *to batch* is the distance to the batch optimum.",)),
)
QUICK_KEYS = ("vp_isam", "vp", "mrclam1", "islsjf535", "islsjf8240", "dlr")
FIGURE_RUN = ("vp", "submap")  # (dataset key, method label) drawn in victoria_park.png
MAP_COMPARISON = (("vp_isam", "submap"), ("vp", "submap"))  # Victoria Park with ids vs from raw detections
VP_FRAME_PRIOR_SIGMA = (5.0, 5.0, math.radians(5.0))
"""Both Victoria Park runs start at the origin, but track different points of the car (the raw
loader the laser, 3.78 m ahead of the rear axle): a loose prior on one frame in the other."""


# --------------------------------------------------------------------------- one run (child)


def _messages(caught, folder: Path) -> list[str]:
    """Distinct warning messages, first line each, in order; paths relative to the data ``folder``."""
    out: list[str] = []
    for w in caught:
        text = strip_folder(str(w.message).splitlines()[0], folder)[:300]
        if text not in out:
            out.append(text)
    return out


def _warning_text(value: Any) -> str | None:
    """An estimator's ``warnings`` diagnostic (a string or a list of them) as one string; ``None`` if empty."""
    text = "; ".join(value) if isinstance(value, (list, tuple)) else (value or "")
    return text or None


def measure(spec: dict[str, Any]) -> dict[str, Any]:
    """Load, run and evaluate one (dataset, method); a Python exception becomes the row's status."""
    import numpy as np

    from submap_slam.datasets import data_dir, load_dataset
    from submap_slam.evaluation import evaluate, metrics
    from submap_slam.runner import run

    row: dict[str, Any] = {"status": "ok"}
    phase = "loading the dataset"
    folder = data_dir()
    try:
        kind, _, arg = spec["spec"].partition(":")
        resolved = f"{kind}:{folder / arg}" if arg else f"{kind}:{folder / 'victoria_park'}"
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            dataset = first_steps(load_dataset(resolved, options=spec["options"]), spec["steps"])
        row.update(dataset_name=dataset.name, steps=len(dataset.steps), detections=dataset.num_observations,
                   true_landmarks=None if dataset.truth is None else len(dataset.truth.landmark_ids),
                   gps_fixes=None if dataset.reference is None else len(dataset.reference.times),
                   duration_s=float(dataset.times[-1] - dataset.times[0]), load_warnings=_messages(caught, folder))
        phase = "running"
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            result = run(spec["method"], dataset, spec["config"])
            phase = "evaluating"
            scores = evaluate(result, dataset)
        row["run_warnings"] = _messages(caught, folder)
    except Exception as exc:  # a failing run is a row of the table
        message = strip_folder(str(exc).splitlines()[0] if str(exc) else "", folder)[:200]
        row.update(status=f"failed while {phase}: {type(exc).__name__}: {message}", traceback=traceback.format_exc())
        row["peak_rss_mb"] = peak_rss_mb()
        return row
    d = result.diagnostics
    row.update(scores)
    row.update(finalize_time=result.finalize_time, peak_rss_mb=peak_rss_mb(),
               submaps=d.get("submaps"), loop_closures=d.get("loop_accepted"), loop_candidates=d.get("loop_candidates"),
               loop_rejected=d.get("loop_rejected"), estimator_warnings=_warning_text(d.get("warnings")))
    row.update({k: v for k, v in d.items() if k.startswith(("batch_", "initial", "iterations", "final_error",
                                                            "odometry_", "optimisation", "covariance"))
                and isinstance(v, (int, float, str))})
    if spec.get("save_poses"):
        np.save(spec["save_poses"], result.poses)
    if spec.get("save_map"):
        np.savez(spec["save_map"], xy=result.landmarks.xy, cov=result.landmarks.cov)
    if spec.get("batch_poses") and Path(spec["batch_poses"]).exists():
        optimum = np.load(spec["batch_poses"])
        if optimum.shape == result.poses.shape:
            row["ate_to_batch"] = metrics.ate(result.poses, optimum).rmse
    if spec.get("figure"):
        draw_victoria_park(Path(spec["figure"]), dataset, result, scores)
    return row


def draw_victoria_park(path: Path, dataset, result, scores: dict[str, float]) -> None:
    """The map of ``result`` with submap frames, loop closures and the GPS fixes
    (``plot_results`` draws the estimate aligned onto the GPS)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from submap_slam.reporting.plot import plot_results

    d = result.diagnostics
    title = (f"Victoria Park, raw logs: submap SLAM, unknown association (nn)\n"
             f"{d.get('submaps', 0)} submaps, {d.get('loop_accepted', 0)} loop closures, "
             f"{len(result.landmarks)} landmarks; GPS error RMSE {scores['ate_reference']:.2f} m, "
             f"median {scores['ate_reference_median']:.2f} m")
    fig = plot_results(dataset, [result], title=title)
    fig.savefig(path, dpi=130)
    plt.close(fig)


# --------------------------------------------------------------------------- orchestration (parent)


def run_method(spec: dict[str, Any], timeout: float) -> dict[str, Any]:
    """:func:`measure` in a fresh interpreter, killed after ``timeout`` seconds."""
    child = run_child(__file__, spec, timeout, label=f"{spec['method']} on {spec['spec']}")
    row = child.outcome_row(timeout)
    row["child_wall_s"] = child.wall_s
    return row


COLUMNS = [  # (key, header, format); a column whose values are all missing in a dataset's rows is left out
    ("label", "method", ""),
    ("association", "association", ""),
    ("ate", "ATE [m]", ".3f"),
    ("ate_reference", "ATE vs GPS [m]", ".2f"),
    ("ate_reference_median", "median vs GPS [m]", ".2f"),
    ("ate_to_batch", "to batch [m]", ".3f"),
    ("landmark_rmse", "landmark RMSE [m]", ".3f"),
    ("pose_nees", "pose NEES", ".2f"),
    ("landmark_nees", "landmark NEES", ".2f"),
    ("landmarks_int", "landmarks", "d"),
    ("submaps", "submaps", "d"),
    ("loop_closures", "loop closures", "d"),
    ("total_time", "total [s]", ".1f"),
    ("step_median_ms", "median step [ms]", ".3f"),
    ("step_max_ms", "worst step [ms]", ".0f"),
    ("peak_rss_mb", "peak RSS [MB]", ".0f"),
    ("status_short", "status", ""),
]


def _present(value: Any) -> bool:
    return value is not None and not (isinstance(value, float) and math.isnan(value))


def _display(row: dict[str, Any]) -> dict[str, Any]:
    """``row`` with the derived cells of the table."""
    out = dict(row)
    if _present(row.get("landmarks")):
        out["landmarks_int"] = int(row["landmarks"])
    for key in ("step_median", "step_max"):
        if _present(row.get(key)):
            out[f"{key}_ms"] = 1e3 * row[key]
    out["status_short"] = "ok" if row["status"] == "ok" else row["status"].split(":")[0]
    return out


def dataset_table(rows: list[dict[str, Any]]) -> str:
    from submap_slam.reporting.tables import markdown_table

    shown = [_display(r) for r in rows]
    columns = [c for c in COLUMNS if c[0] in ("label", "status_short") or any(_present(r.get(c[0])) for r in shown)]
    return markdown_table(shown, columns)


def dataset_notes(entry: dict[str, Any], rows: list[dict[str, Any]]) -> list[str]:
    """The entry's own notes, then what the runs said: failures, solver details, warnings."""
    notes = list(entry["notes"])
    first = next((r for r in rows if r.get("steps") is not None), None)
    if first is not None:
        parts = [f"{first['steps']:,} steps" + (f" ({first['duration_s']:.0f} s of data)" if entry["timestamps"] else ""),
                 f"{first['detections']:,} detections"]
        if first.get("true_landmarks") is not None:
            parts.append(f"{first['true_landmarks']} true landmarks")
        if first.get("gps_fixes") is not None:
            parts.append(f"{first['gps_fixes']} GPS fixes")
        notes.insert(0, f"`{entry['spec']}`" + (f" with {json.dumps(entry['options'])}" if entry["options"] else "")
                     + (f", first {entry['steps']} steps" if entry["steps"] else "") + ": " + ", ".join(parts) + ".")
        if first.get("load_warnings"):
            notes.append("Loader: " + " / ".join(first["load_warnings"]))
    by_label = {r["label"]: r for r in rows}
    for r in rows:
        if r["status"] != "ok":
            notes.append(f"`{r['label']}`: {r['status']}.")
    batch, odo = by_label.get("batch"), by_label.get("odometry")
    if batch is not None and batch["status"] == "ok":
        start = batch.get("initialisation_used")
        text = (f"`batch`: LM from {start}, {batch.get('iterations')} iterations, ½χ² "
                f"{batch.get('initial_error', float('nan')):.6g} → {batch.get('final_error', float('nan')):.6g}")
        if batch.get("estimator_warnings"):
            text += f" ({batch['estimator_warnings']})"
        notes.append(text + ".")
        metric = "ate" if _present(batch.get("ate")) else None
        if metric and odo is not None and odo["status"] == "ok" and _present(odo.get(metric)):
            if abs(batch[metric] - odo[metric]) <= 0.05 * odo[metric]:
                notes.append(f"**`batch` stayed at dead reckoning**: its ATE ({batch[metric]:.3f} m) is that of "
                             f"`odometry` ({odo[metric]:.3f} m) within 5 %.")
    for r in rows:
        if r["label"] != "batch" and r["status"] == "ok" and r.get("estimator_warnings"):
            notes.append(f"`{r['label']}` warnings: {r['estimator_warnings']}")
    for r in rows:
        if r.get("note"):
            notes.append(f"`{r['label']}`: non-default setting {r['note']}.")
    return list(dict.fromkeys(notes))


def write_markdown(path: Path, report: dict[str, Any]) -> None:
    settings, info = report["settings"], report["machine"]
    lines = [
        "# Real datasets: every method, default settings",
        "",
        f"`python benchmarks/datasets.py{' --quick' if settings['quick'] else ''}`: `runner.run(method, dataset, "
        "config)` then `evaluation.evaluate`, each run in a fresh subprocess, one after the other. Data from "
        f"`$SUBMAP_SLAM_DATA` (a folder named `{settings['data_dir']}`; the paths below are relative to it)."
        + (" **Quick run: truncated datasets, a subset.**" if settings["quick"] else ""),
        "",
        "Columns: *ATE* SE(2)-aligned position RMSE against the truth; *ATE vs GPS* the same against the GPS fixes "
        "(raw Victoria Park); *to batch* the ATE against the batch optimum's trajectory (same data, known "
        "association: the accuracy ceiling); *landmark RMSE* by true id after the same alignment; *pose NEES* the "
        "mean over the steps of the robot's NEES (χ²₃: 3 when consistent), *landmark NEES* over the landmarks (χ²₂: 2); "
        "*landmarks* in the final map; *loop closures* accepted between non-consecutive submaps (unknown association "
        "only: with ids, submaps share landmarks by id); *total* steps + `finalize`; *peak RSS* of the run's "
        "subprocess (interpreter and dataset included). Times are wall-clock on a shared machine: compare within a table.",
        "",
    ]
    for entry in report["datasets"]:
        rows = [r for r in report["rows"] if r["dataset"] == entry["key"]]
        lines += [f"## {entry['title']}", "", dataset_table(rows), ""]
        lines += [f"- {n}" for n in dataset_notes(entry, rows)]
        lines.append("")
    if report.get("map_comparison"):
        lines += ["## Victoria Park: raw detections against the iSAM file", "",
                  "The two runs share no time base nor landmark ids, so their maps are compared: the `submap` map "
                  "from the raw logs (`nn`) paired one-to-one with the `submap` map of the iSAM file (ids) by CCDA "
                  f"with a loose prior on the frame offset (σ {VP_FRAME_PRIOR_SIGMA[0]:.0f} m, "
                  f"{math.degrees(VP_FRAME_PRIOR_SIGMA[2]):.0f}°; `evaluation.association_scoring.map_agreement`), then the "
                  "distances of the pairs after the fitted offset.", "",
                  f"- {_comparison_text(report['map_comparison'])}", ""]
    if report.get("figure"):
        lines += ["## Figure", "", f"![Victoria Park]({report['figure']}) — {report['figure_caption']}", ""]
    lines += [
        "## Machine",
        "",
        cpus_line(info),
        f"- {versions_text(info)}, gtsam {info.get('gtsam')}, "
        f"BLAS: {'; '.join(info['blas']) or 'unknown'} (one thread during each run)",
        f"- load average (1, 5, 15 min) {load_text(info)}",
        f"- total wall time of the benchmark: {report['total_wall_s']:.0f} s",
        "",
    ]
    path.write_text("\n".join(lines))


def compare_victoria_park_maps(isam_map: Path, raw_map: Path) -> dict[str, Any] | None:
    """The agreement of the raw-log map with the iSAM-file map (``None`` when either run is missing)."""
    import numpy as np

    from submap_slam.estimators import LandmarkMap
    from submap_slam.evaluation.association_scoring import map_agreement

    if not (isam_map.exists() and raw_map.exists()):
        return None
    maps = []
    for path in (isam_map, raw_map):
        data = np.load(path)
        maps.append(LandmarkMap(np.arange(len(data["xy"])), data["xy"], data["cov"]))
    agreement = map_agreement(*maps, np.zeros(3), np.diag(np.square(VP_FRAME_PRIOR_SIGMA)))
    return None if agreement is None else agreement.as_dict()


def _comparison_text(c: dict[str, Any]) -> str:
    x, y, theta = c["transform"]
    return (f"{c['matched']} of the iSAM map's {c['reference_landmarks']} landmarks paired with the raw map's "
            f"{c['other_landmarks']}; distance median {c['median']:.2f} m, RMS {c['rms']:.2f} m, 90th percentile "
            f"{c['p90']:.2f} m; raw frame at ({x:.2f} m, {y:.2f} m, {math.degrees(theta):.1f}°) in the iSAM frame")


def main(argv: list[str] | None = None) -> int:
    parser = benchmark_parser(__doc__, __file__, "six datasets (see --only), truncated")
    parser.add_argument("--only", nargs="+", metavar="KEY", choices=[e.key for e in ENTRIES],
                        help=f"datasets to run, of {', '.join(e.key for e in ENTRIES)} "
                             f"{default_text('all', QUICK_KEYS)}")
    parser.add_argument("--timeout", type=float, default=DEFAULT_TIMEOUT, metavar="SECONDS",
                        help=f"a run is killed after this {default_text(f'{DEFAULT_TIMEOUT:.0f}')}")
    add_child_options(parser)
    args = parser.parse_args(argv)
    if serve_child(args, measure):  # one run, inside the fresh subprocess
        return 0

    from submap_slam.datasets import data_dir

    keys = args.only or (QUICK_KEYS if args.quick else [e.key for e in ENTRIES])
    entries = [e for e in ENTRIES if e.key in keys]
    info = machine_info(gtsam=True)
    args.out.mkdir(parents=True, exist_ok=True)
    figure = args.out / "victoria_park.png"
    t_start = time.perf_counter()
    print(f"datasets: {', '.join(e.key for e in entries)}{' (quick)' if args.quick else ''}; data {data_dir()}; "
          f"time limit {args.timeout:.0f} s a run; {info['cpu_count']} CPUs, load {fmt_load(info['load_average_start'])}",
          flush=True)
    rows: list[dict[str, Any]] = []
    described: list[dict[str, Any]] = []
    figure_caption = None
    with tempfile.TemporaryDirectory() as tmp:
        for entry in entries:
            options = entry.quick_options if args.quick else {}
            steps = entry.quick_steps if args.quick else None
            described.append({"key": entry.key, "title": entry.title, "spec": entry.spec, "options": options,
                              "steps": steps, "notes": list(entry.notes), "timestamps": entry.timestamps})
            batch_poses = str(Path(tmp) / f"{entry.key}_batch.npy")
            order = sorted(entry.methods, key=lambda m: m.method != "batch")  # batch first: the others compare with it
            done: dict[str, dict[str, Any]] = {}
            for m in order:
                spec = {"spec": entry.spec, "options": options, "steps": steps, "method": m.method, "config": m.config,
                        "save_poses": batch_poses if m.method == "batch" else None,
                        "batch_poses": batch_poses if m.method != "batch" else None,
                        "figure": str(figure) if (entry.key, m.label) == FIGURE_RUN else None,
                        "save_map": str(Path(tmp) / f"{entry.key}_{m.label}_map.npz") if (entry.key, m.label) in MAP_COMPARISON else None}
                row = run_method(spec, args.timeout)
                row.update(dataset=entry.key, label=m.label, method=m.method, association=m.association, config=m.config,
                           note=m.note)
                done[m.label] = row
                if row["status"] == "ok":
                    acc = next((f"{k} {row[k]:.3f} m" for k in ("ate", "ate_reference", "ate_to_batch") if _present(row.get(k))), "")
                    print(f"  {entry.key:10s} {m.label:8s}: {row['steps']:6d} steps, total {row['total_time']:7.1f} s, "
                          f"median step {1e3 * row['step_median']:7.3f} ms, {acc}, {int(row['landmarks'])} landmarks"
                          + (f", {row['submaps']} submaps" if row.get("submaps") else "")
                          + (f", {row['loop_closures']} loop closures" if row.get("loop_closures") is not None else "")
                          + f" [{time.perf_counter() - t_start:.0f} s]", flush=True)
                else:
                    print(f"  {entry.key:10s} {m.label:8s}: {row['status']} [{time.perf_counter() - t_start:.0f} s]", flush=True)
                if spec["figure"] and row["status"] == "ok":
                    figure_caption = (f"raw Victoria Park{' (first ' + str(options.get('max_duration')) + ' s)' if options else ''}: "
                                      f"the `submap` (nn) map, its {row['submaps']} submap frames (green arrows), "
                                      f"{row['loop_closures']} loop closures (dotted), landmarks with 95 % ellipses, "
                                      "and the GPS fixes in the map's frame.")
            rows += [done[m.label] for m in entry.methods]
        comparison = compare_victoria_park_maps(*(Path(tmp) / f"{key}_{label}_map.npz" for key, label in MAP_COMPARISON))
    if comparison is not None:
        print(f"\nVictoria Park, raw vs iSAM maps: {_comparison_text(comparison)}")
    info["load_average_end"] = load_average()
    total_wall = time.perf_counter() - t_start
    report = {"settings": {"quick": args.quick, "datasets": list(keys), "timeout": args.timeout, "data_dir": data_dir().name},
              "machine": info, "datasets": described, "rows": rows, "total_wall_s": total_wall,
              "figure": figure.name if figure_caption else None, "figure_caption": figure_caption,
              "map_comparison": comparison}
    for entry in described:
        print(f"\n## {entry['title']}\n")
        print(dataset_table([r for r in rows if r["dataset"] == entry["key"]]))
    print(f"\ntotal wall time: {total_wall:.0f} s")
    write_markdown(args.out / "datasets.md", report)
    write_json(args.out / "datasets.json", report, indent=2)
    print(f"wrote {args.out / 'datasets.md'}, {args.out / 'datasets.json'}" + (f", {figure}" if figure_caption else ""))
    return 0


if __name__ == "__main__":
    sys.exit(main())
