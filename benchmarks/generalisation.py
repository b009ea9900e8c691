#!/usr/bin/env python
"""Unknown data association everywhere: every real dataset with its ids withheld, and random simulated worlds.

Methods (the library's defaults but for the association mode, the same on every dataset):
``ekf/nn`` (plain EKF-SLAM, ``{"association": {"mode": "nn"}}``), ``submap/nn`` (submap SLAM,
``{"local": {"association": {"mode": "nn"}}}``: nearest neighbour in the local filters, CCDA and
PCM between submaps) and ``submap/jcbb`` (``{"local": {"association": {"mode": "jcbb"}}}``),
against ``batch/known``, the batch optimum with the dataset's landmark ids (the reference).

Datasets (each run in a fresh subprocess of this script, killed after ``--timeout`` on a real dataset,
``--world-timeout`` on a random world):

- the real ones under :func:`submap_slam.datasets.data_dir`: Victoria Park's iSAM file
  (``isam:victoria_park/victoriaPark.txt``, no truth) and raw logs (``vp``: no ids, no batch;
  scored against the GPS), MRCLAM dataset 1 robots 1-5 (Vicon truth; the batch reference starts
  from an iSAM2 pass, ``initialisation = isam2``, as in ``benchmarks/datasets.py``: from dead
  reckoning LM stops at its iteration limit), the I-SLSJF worlds of 535 and 8240 steps and DLR
  (``g2o:dlr/dlr.g2o``, no truth);
- random worlds ``random-world-<seed>`` of :mod:`submap_slam.datasets.random_worlds`, seeds
  ``--seeds`` (default 0-29), with the caps ``--max-steps`` and ``--max-landmarks``: every
  parameter drawn from ranges wider than the other benchmarks' worlds (layout, sensor range and
  field of view, noises, detection probability, clutter, route and revisits); no kidnap.

Reported per run: **ratio** = ATE ÷ the known-id batch's ATE (SE(2)-aligned position RMSE against
the truth); where there is no truth (Victoria Park iSAM file, DLR) the RMS distance to the
known-id batch trajectory after SE(2) alignment instead (**to batch**, metres: the batch's own is
0, so there is no ratio), and on the raw Victoria Park logs the ATE against the GPS (no batch:
the logs have no ids); local association precision and recall per detection, duplicated
landmarks ÷ true landmarks seen and map landmarks ÷ true landmarks seen
(:func:`~submap_slam.evaluation.association_scoring.association_scores`, wherever the dataset has
ids to score with); loop closures accepted by ``submap`` and their precision
(:func:`~submap_slam.evaluation.association_scoring.loop_closure_scores`, where there is truth);
kidnaps detected (``submap`` diagnostics ``kidnaps_detected``: no dataset here has a kidnap, so
every one is false; the EKF has no kidnap detection); total time (steps + ``finalize``), peak
RSS of the subprocess, status. Summary over the random worlds, per method: median and worst
ratio, worlds over 1.1 and 1.5, worlds with a false kidnap.

The known-id batch runs are cached in ``--out``/``generalisation_cache/``, keyed by a digest of
the dataset as loaded (steps, detections, models) and of the batch solver's source files
(``submap_slam/fusion/``, ``estimators/batch.py``, ``models.py``, ``geometry.py``,
``stream.py``): a re-run recomputes only the other methods (``--no-cache`` recomputes all).

Run from the repository root::

    python benchmarks/generalisation.py                  # full run, ~35 min on 2 cores (~20 with the batch cache)
    python benchmarks/generalisation.py --quick          # smoke run, < 3 min (writes to --out too)
    python benchmarks/generalisation.py --only worlds    # the random worlds only (or: real)

Outputs (``--out``, default ``benchmarks/results``): ``generalisation.md`` (summary, the real
datasets, every world), ``generalisation.json`` (every row, the world parameters, the settings,
the machine) and ``generalisation.png`` (ratio per world and method on a log axis with the 1.1
and 1.5 lines; the real datasets beside).
"""

from __future__ import annotations

import concurrent.futures
import hashlib
import json
import math
import shutil
import sys
import tempfile
import time
import traceback
import warnings
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any

from submap_slam.bench import (add_child_options, benchmark_parser, cpus_line, default_text, first_steps, fmt_load,
                               load_average, load_text, machine_info, peak_rss_mb, run_child, serve_child,
                               strip_folder, versions_text, write_json)

METHODS: tuple[tuple[str, str, dict[str, Any]], ...] = (
    ("ekf/nn", "ekf", {"association": {"mode": "nn"}}),
    ("submap/nn", "submap", {"local": {"association": {"mode": "nn"}}}),
    ("submap/jcbb", "submap", {"local": {"association": {"mode": "jcbb"}}}),
)
"""``(label, registry name, configuration)`` of the unknown-association methods."""
BATCH_LABEL = "batch/known"
SEEDS, QUICK_SEEDS = tuple(range(30)), (2, 3, 11)
MAX_STEPS, QUICK_MAX_STEPS = 3000, 400
MAX_LANDMARKS, QUICK_MAX_LANDMARKS = 400, 100
DEFAULT_TIMEOUT, DEFAULT_WORLD_TIMEOUT, DEFAULT_WORKERS = 900.0, 300.0, 2
RATIO_LINES = (1.1, 1.5)
BATCH_SOURCES = ("fusion", "estimators/batch.py", "estimators/base.py", "models.py", "geometry.py", "stream.py")
"""Files and folders of ``submap_slam/`` whose text keys the batch cache."""


@dataclass(frozen=True)
class Real:
    """A real dataset of the benchmark.

    Attributes:
        key: short name (file names, tables).
        title: its name in the tables.
        spec: ``KIND:PATH``, the path relative to the data folder (``vp``: the raw Victoria Park logs).
        truth: it has ground truth (the ratio is defined); else the distance to the batch.
        batch: the known-id batch reference runs (the dataset has landmark ids).
        batch_config: the reference's configuration.
        quick_options: loader options of ``--quick``; quick_steps: ``--quick`` keeps the first steps.
    """

    key: str
    title: str
    spec: str
    truth: bool
    batch: bool = True
    batch_config: dict[str, Any] = field(default_factory=dict)
    quick_options: dict[str, Any] = field(default_factory=dict)
    quick_steps: int | None = None


REAL: tuple[Real, ...] = (
    Real("vp_isam", "Victoria Park, iSAM file", "isam:victoria_park/victoriaPark.txt", truth=False, quick_steps=800),
    Real("vp", "Victoria Park, raw logs (GPS)", "vp", truth=False, batch=False, quick_options={"max_duration": 60.0}),
    *(Real(f"mrclam{n}", f"MRCLAM 1, robot {n}", f"mrclam:mrclam/MRCLAM_Dataset1#{n}", truth=True,
           batch_config={"initialisation": "isam2"}, quick_options={"max_duration": 40.0}) for n in range(1, 6)),
    Real("islsjf535", "I-SLSJF 535 steps", "islsjf:islsjf/535_data_5_local_maps", truth=True),
    Real("islsjf8240", "I-SLSJF 8240 steps", "islsjf:islsjf/8240_data_50_local_maps", truth=True, quick_steps=1500),
    Real("dlr", "DLR (g2o)", "g2o:dlr/dlr.g2o", truth=False, quick_steps=400),
)
QUICK_REAL = ("vp_isam", "vp", "mrclam1", "islsjf535", "dlr")


# --------------------------------------------------------------------------- one run (child)


def _load(spec: dict[str, Any]):
    """The dataset of a run spec: a real one (path under the data folder) or a random world."""
    if spec["source"] == "world":
        from submap_slam.datasets.random_worlds import random_world

        return random_world(spec["seed"], spec["max_steps"], spec["max_landmarks"])
    from submap_slam.datasets import data_dir, load_dataset

    kind, _, arg = spec["spec"].partition(":")
    folder = data_dir()
    resolved = f"{kind}:{folder / arg}" if arg else f"{kind}:{folder / 'victoria_park'}"
    return first_steps(load_dataset(resolved, options=spec["options"]), spec["steps"])


def dataset_digest(dataset) -> str:
    """SHA-1 of what a run reads of ``dataset``: models, initial pose and covariance, every step's
    time, control and detections (landmark ids included), the truth's size."""
    import numpy as np

    h = hashlib.sha1()
    h.update(repr((dataset.motion, dataset.sensor, dataset.start_time)).encode())
    for array in (dataset.initial_pose, dataset.initial_cov):
        h.update(np.ascontiguousarray(array, dtype=float).tobytes())
    for step in dataset.steps:
        h.update(np.array([step.time, step.dt], dtype=float).tobytes())
        h.update(np.ascontiguousarray(step.control, dtype=float).tobytes())
        obs = step.observations
        for f in fields(obs):
            value = getattr(obs, f.name)
            if value is not None:
                h.update(np.ascontiguousarray(value).tobytes())
    if dataset.truth is not None:
        h.update(repr((len(dataset.truth.poses), len(dataset.truth.landmarks))).encode())
    return h.hexdigest()


def batch_source_digest() -> str:
    """SHA-1 of the batch solver's source (:data:`BATCH_SOURCES`) and the GTSAM version."""
    from importlib.metadata import version

    import submap_slam

    root = Path(submap_slam.__file__).parent
    h = hashlib.sha1(version("gtsam").encode())
    for name in BATCH_SOURCES:
        path = root / name
        for file in sorted(path.rglob("*.py")) if path.is_dir() else [path]:
            h.update(file.relative_to(root).as_posix().encode())
            h.update(file.read_bytes())
    return h.hexdigest()


def _warning_lines(caught, folder: Path) -> list[str]:
    out: list[str] = []
    for w in caught:
        text = strip_folder(str(w.message).splitlines()[0], folder)[:300]
        if text not in out:
            out.append(text)
    return out


def _warning_list(value: Any) -> list[str]:
    """An estimator's ``warnings`` diagnostic (one string, or a list of them) as a list, at most 10."""
    items = [value] if isinstance(value, str) else list(value or [])
    return [str(w) for w in items if str(w)][:10]


def measure(spec: dict[str, Any]) -> dict[str, Any]:
    """Load, run and score one (dataset, method); the poses go to ``spec["poses_out"]`` (``.npy``).

    A Python exception becomes the row's status. The batch reference is read from the cache
    (``spec["cache_dir"]``) when its key is there (unless ``spec["refresh"]``), and written to it otherwise.
    """
    import numpy as np

    from submap_slam.datasets import data_dir
    from submap_slam.evaluation import evaluate
    from submap_slam.evaluation.association_scoring import (association_scores, loop_closure_scores,
                                                            loop_closures_from_result)
    from submap_slam.runner import run
    from submap_slam.stream import UNKNOWN_ID

    folder = data_dir()
    row: dict[str, Any] = {"status": "ok"}
    phase = "loading the dataset"
    try:
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            dataset = _load(spec)
        row.update(dataset_name=dataset.name, steps=len(dataset.steps), detections=dataset.num_observations,
                   true_landmarks=None if dataset.truth is None else len(dataset.truth.landmark_ids),
                   load_warnings=_warning_lines(caught, folder))
        cache = None
        if spec.get("cache_dir"):
            phase = "looking up the batch cache"
            key = hashlib.sha1(json.dumps([dataset_digest(dataset), batch_source_digest(), spec["config"]],
                                          sort_keys=True).encode()).hexdigest()[:20]
            cache = Path(spec["cache_dir"]) / f"batch-{key}"
            if not spec.get("refresh") and cache.with_suffix(".json").exists() and cache.with_suffix(".npy").exists():
                cached = json.loads(cache.with_suffix(".json").read_text())
                shutil.copyfile(cache.with_suffix(".npy"), spec["poses_out"])
                return {**cached, "cached": True, "peak_rss_mb_lookup": peak_rss_mb()}
        phase = "running"
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            result = run(spec["method"], dataset, spec["config"])
            phase = "evaluating"
            scores = evaluate(result, dataset)
        row["run_warnings"] = _warning_lines(caught, folder)
        phase = "scoring the association"
        d = result.diagnostics
        row.update({k: scores[k] for k in ("ate", "ate_reference", "ate_reference_median", "landmarks", "total_time",
                                           "step_median", "step_max")})
        row.update(finalize_time=result.finalize_time, peak_rss_mb=peak_rss_mb(),
                   estimator_warnings=_warning_list(d.get("warnings")))
        if np.any(result.observation_ids != UNKNOWN_ID):
            a = association_scores(result)
            seen = a.true_landmarks_seen
            row.update(precision=a.precision, recall=a.recall, duplicate_landmarks=a.duplicate_landmarks,
                       merged_landmarks=a.merged_landmarks, spurious_landmarks=a.spurious_landmarks,
                       map_landmarks=a.map_landmarks, true_landmarks_seen=seen,
                       duplicates_per_true=a.duplicate_landmarks / seen if seen else None,
                       map_per_true=(a.map_landmarks - a.spurious_landmarks) / seen if seen else None)
        if spec["method"] == "submap":
            row.update(submaps=d.get("submaps"), loop_closures=d.get("loop_accepted", 0),
                       loop_candidates=d.get("loop_candidates", 0), kidnaps_detected=d.get("kidnaps_detected", 0),
                       relocalisations=d.get("relocalisations", 0))
            if dataset.truth is not None and row.get("precision") is not None:
                closures = loop_closure_scores(loop_closures_from_result(result), result, dataset)
                row.update(loop_closure_precision=closures.precision, false_loop_closures=closures.false,
                           loop_closure_recall=closures.recall, revisiting_submaps=closures.revisits)
        np.save(spec["poses_out"], result.poses)
    except Exception as exc:  # a failing run is a row of the table
        message = strip_folder(str(exc).splitlines()[0] if str(exc) else "", folder)[:200]
        row.update(status=f"failed while {phase}: {type(exc).__name__}: {message}", traceback=traceback.format_exc())
        row["peak_rss_mb"] = peak_rss_mb()
        return row
    if cache is not None:
        cache.parent.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(spec["poses_out"], cache.with_suffix(".npy"))
        write_json(cache.with_suffix(".json"), row)
    return row


# --------------------------------------------------------------------------- orchestration (parent)


@dataclass(frozen=True)
class Job:
    """One run: the dataset's key and kind, the method label, the child's spec."""

    dataset: str
    kind: str  # "real" or "world"
    label: str
    spec: dict[str, Any]


def poses_file(folder: Path, dataset: str, label: str) -> Path:
    """Where the run of method ``label`` on ``dataset`` leaves its poses."""
    return folder / f"{dataset}-{label.replace('/', '-')}.npy"


def jobs(real: list[Real], seeds: list[int], quick: bool, max_steps: int, max_landmarks: int, tmp: Path,
         cache_dir: Path, refresh: bool = False) -> list[Job]:
    """Every run, the batch references first (the long real ones lead: both workers stay busy);
    ``refresh``: the batch runs ignore the cache's entries (and replace them)."""
    out: list[Job] = []
    datasets: list[tuple[str, str, dict[str, Any], bool, dict[str, Any]]] = []
    for entry in real:
        spec = {"source": "real", "spec": entry.spec, "options": entry.quick_options if quick else {},
                "steps": entry.quick_steps if quick else None}
        datasets.append((entry.key, "real", spec, entry.batch, entry.batch_config))
    for seed in seeds:
        spec = {"source": "world", "seed": seed, "max_steps": max_steps, "max_landmarks": max_landmarks}
        datasets.append((f"world{seed}", "world", spec, True, {}))
    for key, kind, spec, batch, batch_config in datasets:
        if batch:
            out.append(Job(key, kind, BATCH_LABEL, {**spec, "method": "batch", "config": batch_config,
                                                     "cache_dir": str(cache_dir), "refresh": refresh,
                                                     "poses_out": str(poses_file(tmp, key, BATCH_LABEL))}))
    for key, kind, spec, _, _ in datasets:
        for label, method, config in METHODS:
            out.append(Job(key, kind, label, {**spec, "method": method, "config": config,
                                              "poses_out": str(poses_file(tmp, key, label))}))
    return out


def run_job(job: Job, timeout: float) -> dict[str, Any]:
    """:func:`measure` in a fresh interpreter, killed after ``timeout`` seconds (a row either way)."""
    child = run_child(__file__, job.spec, timeout, label=f"{job.label} on {job.dataset}")
    row = child.outcome_row(timeout)
    row.update(dataset=job.dataset, kind=job.kind, method=job.label, child_wall_s=child.wall_s)
    return row


def _ok(row: dict[str, Any] | None) -> bool:
    return row is not None and row["status"] == "ok"


def _finite(value: Any) -> bool:
    return isinstance(value, (int, float)) and math.isfinite(value)


def add_references(rows: list[dict[str, Any]], tmp: Path) -> None:
    """Each row's ``ratio`` (ATE ÷ batch ATE) and ``to_batch`` (m, RMS distance to the batch
    trajectory after SE(2) alignment), where the batch reference ran."""
    import numpy as np

    from submap_slam.evaluation import metrics

    batch = {r["dataset"]: r for r in rows if r["method"] == BATCH_LABEL}
    for row in rows:
        ref = batch.get(row["dataset"])
        row["ratio"] = row["to_batch"] = None
        if not (_ok(row) and _ok(ref)):
            continue
        if _finite(row.get("ate")) and _finite(ref.get("ate")) and ref["ate"] > 0:
            row["ratio"] = row["ate"] / ref["ate"]
        poses, ref_poses = (poses_file(tmp, row["dataset"], m) for m in (row["method"], BATCH_LABEL))
        if poses.exists() and ref_poses.exists():
            est, opt = np.load(poses), np.load(ref_poses)
            if est.shape == opt.shape and np.all(np.isfinite(est)):
                row["to_batch"] = metrics.ate(est, opt).rmse


def headline(row: dict[str, Any]) -> tuple[str, float | None]:
    """``(what, value)`` of a row's accuracy: the ratio, else the distance to batch, else the GPS ATE."""
    if row.get("ratio") is not None:
        return "ratio", row["ratio"]
    if row.get("to_batch") is not None and row["method"] != BATCH_LABEL:
        return "to batch [m]", row["to_batch"]
    if _finite(row.get("ate_reference")):
        return "ATE vs GPS [m]", row["ate_reference"]
    return "", None


def _median_of(rows: list[dict[str, Any]]):
    """``key → median of the rows' finite values`` (``None`` when there are none)."""
    import numpy as np

    def median(key: str) -> float | None:
        values = [r[key] for r in rows if _finite(r.get(key))]
        return float(np.median(values)) if values else None

    return median


def summarise_worlds(rows: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """Per method, over the random worlds: runs, failures, median and worst ratio, worlds over
    the ratio lines, worlds with a false kidnap, median association figures and time."""
    import numpy as np

    out = []
    for label in [m[0] for m in METHODS] + [BATCH_LABEL]:
        runs = [r for r in rows if r["kind"] == "world" and r["method"] == label]
        ok = [r for r in runs if _ok(r)]
        ratios = [r["ratio"] for r in ok if r.get("ratio") is not None]
        failed = len(runs) - len(ok)
        median = _median_of(ok)
        worst = float(max(ratios)) if ratios else None
        out.append({
            "method": label, "worlds": len(runs), "failed": failed,
            "median_ratio": float(np.median(ratios)) if ratios else None,
            "worst_ratio": math.inf if failed and label != BATCH_LABEL else worst,
            "worst_ok_ratio": worst,
            "worst_world": None if not ratios else next(r["dataset"] for r in ok if r.get("ratio") == worst),
            "over_1_1": sum(x > RATIO_LINES[0] for x in ratios) + failed,
            "over_1_5": sum(x > RATIO_LINES[1] for x in ratios) + failed,
            "false_kidnap_worlds": sum(1 for r in ok if (r.get("kidnaps_detected") or 0) > 0)
            if label.startswith("submap") else None,
            "median_precision": median("precision"), "median_recall": median("recall"),
            "median_duplicates_per_true": median("duplicates_per_true"), "median_map_per_true": median("map_per_true"),
            "worst_map_per_true": max((r["map_per_true"] for r in ok if _finite(r.get("map_per_true"))), default=None),
            "median_time_s": median("total_time"), "sum_time_s": sum(r.get("total_time") or 0.0 for r in ok),
        })
    return out


def done_when(summary: list[dict[str, Any]]) -> list[str]:
    """The issue's criteria on the random worlds, per method: median ≤ 1.1, worst ≤ 1.5, no false kidnap."""
    lines = []
    for s in summary:
        if s["method"] == BATCH_LABEL:
            continue
        checks = [f"median {_fmt(s['median_ratio'])} {'≤' if (s['median_ratio'] or math.inf) <= 1.1 else '>'} 1.1",
                  f"worst {_fmt(s['worst_ratio'])} {'≤' if s['worst_ratio'] is not None and s['worst_ratio'] <= 1.5 else '>'} 1.5"]
        passed = (s["median_ratio"] or math.inf) <= 1.1 and s["worst_ratio"] is not None and s["worst_ratio"] <= 1.5
        if s["false_kidnap_worlds"] is not None:
            checks.append(f"{s['false_kidnap_worlds']} worlds with a false kidnap")
            passed = passed and s["false_kidnap_worlds"] == 0
        lines.append(f"`{s['method']}`: {'**met**' if passed else '**not met**'} ({'; '.join(checks)})")
    return lines


def _fmt(value: Any, spec: str = ".2f") -> str:
    if value is None:
        return "–"
    if isinstance(value, float) and math.isinf(value):
        return "∞ (a run failed)"
    return format(value, spec)


SUMMARY_COLUMNS = [
    ("method", "method", ""), ("worlds", "worlds", "d"), ("failed", "failed", "d"),
    ("median_ratio", "median ATE ratio", ".2f"), ("worst_ok_ratio", "worst ATE ratio", ".2f"),
    ("worst_world", "worst world", ""), ("over_1_1", "> 1.1", "d"), ("over_1_5", "> 1.5", "d"),
    ("false_kidnap_worlds", "worlds with false kidnap", "d"), ("median_precision", "precision (median)", ".3f"),
    ("median_recall", "recall (median)", ".3f"), ("median_duplicates_per_true", "duplicates ÷ true (median)", ".3f"),
    ("worst_map_per_true", "map ÷ true (worst)", ".2f"), ("median_time_s", "time [s] (median)", ".1f"),
]
RUN_COLUMNS = [
    ("title", "dataset", ""), ("method", "method", ""), ("ate", "ATE [m]", ".3f"), ("ratio", "ratio", ".2f"),
    ("to_batch", "to batch [m]", ".3f"), ("ate_reference", "ATE vs GPS [m]", ".2f"),
    ("precision", "precision", ".3f"), ("recall", "recall", ".3f"), ("duplicates_per_true", "dup ÷ true", ".3f"),
    ("map_per_true", "map ÷ true", ".2f"), ("loop_text", "loops (precision, recall)", ""),
    ("kidnaps_detected", "false kidnaps", "d"), ("total_time", "time [s]", ".1f"), ("peak_rss_mb", "RSS [MB]", ".0f"),
    ("status_short", "status", ""),
]
WORLD_COLUMNS = [
    ("dataset", "world", ""), ("layout", "layout", ""), ("route", "route", ""), ("steps", "steps", "d"),
    ("true_landmarks", "landmarks", "d"), ("max_range", "range [m]", ".0f"), ("field_of_view_deg", "FOV [°]", ".0f"),
    ("sigma_range", "σr [m]", ".2f"), ("sigma_bearing_deg", "σβ [°]", ".2f"), ("p_detect", "P_D", ".2f"),
    ("clutter_rate", "clutter", ".1f"), ("heading_noise_deg", "heading [°/√m]", ".2f"),
    ("batch_ate", "batch ATE [m]", ".3f"),
    *((f"ratio:{m[0]}", f"{m[0]} ratio", ".2f") for m in METHODS),
    *((f"kidnaps:{m[0]}", f"{m[0]} kidnaps", "d") for m in METHODS if m[1] == "submap"),
    *((f"map_per_true:{m[0]}", f"{m[0]} map ÷ true", ".2f") for m in METHODS),
]


def _display(row: dict[str, Any], titles: dict[str, str]) -> dict[str, Any]:
    out = dict(row, title=titles.get(row["dataset"], row["dataset"]))
    out["status_short"] = "ok" if row["status"] == "ok" else row["status"].split(":")[0]
    if row.get("loop_closures") is not None:
        scores = [f"{row[k]:.2f}" for k in ("loop_closure_precision", "loop_closure_recall") if _finite(row.get(k))]
        out["loop_text"] = f"{row['loop_closures']}" + (f" ({', '.join(scores)})" if scores else "")
    return out


def world_rows(rows: list[dict[str, Any]], parameters: dict[str, dict[str, Any]]) -> list[dict[str, Any]]:
    """One row per world: its parameters, the batch ATE and each method's ratio, kidnaps and map ÷ true."""
    out = []
    for key, params in parameters.items():
        mine = {r["method"]: r for r in rows if r["dataset"] == key}
        batch = mine.get(BATCH_LABEL)
        row = {"dataset": key, **params, "steps": batch.get("steps") if batch else None,
               "true_landmarks": batch.get("true_landmarks") if batch else None,
               "batch_ate": batch.get("ate") if _ok(batch) else None}
        for label, _, _ in METHODS:
            r = mine.get(label)
            row[f"ratio:{label}"] = r.get("ratio") if _ok(r) else (math.inf if r else None)
            row[f"kidnaps:{label}"] = r.get("kidnaps_detected") if _ok(r) else None
            row[f"map_per_true:{label}"] = r.get("map_per_true") if _ok(r) else None
        out.append(row)
    return out


def write_markdown(path: Path, report: dict[str, Any]) -> None:
    from submap_slam.reporting.tables import markdown_table

    settings, info = report["settings"], report["machine"]
    titles = {e["key"]: e["title"] for e in report["real"]}
    real_rows = [_display(r, titles) for r in report["rows"] if r["kind"] == "real"]
    lines = [
        "# Generalisation: unknown association on every real dataset and on random worlds",
        "",
        f"`python benchmarks/generalisation.py{' --quick' if settings['quick'] else ''}`: methods "
        + ", ".join(f"`{m}`" for m in settings["methods"]) + f" against `{BATCH_LABEL}` (the batch optimum with "
        "the dataset's landmark ids), library defaults but for the association mode; each run in a fresh "
        f"subprocess, {settings['workers']} at a time. Random worlds: seeds {settings['seeds'][0]}–"
        f"{settings['seeds'][-1]} of `submap_slam.datasets.random_worlds` (at most {settings['max_steps']} steps "
        f"and {settings['max_landmarks']} landmarks a world), no kidnap."
        + (" **Quick run: truncated datasets, a few small worlds.**" if settings["quick"] else ""),
        "",
        "*ratio*: ATE ÷ the known-id batch's ATE (SE(2)-aligned RMSE against the truth). *to batch*: RMS distance "
        "to the known-id batch trajectory after SE(2) alignment — the accuracy figure where there is no truth "
        "(Victoria Park iSAM file, DLR). *ATE vs GPS*: raw Victoria Park, which has no ids (no batch). "
        "*precision* / *recall*: local association per detection against the dataset's ids; *dup ÷ true*: "
        "duplicated landmarks ÷ true landmarks seen; *map ÷ true*: map landmarks not born of clutter ÷ true "
        "landmarks seen; *loops*: loop closures accepted (their precision against the truth, where there is "
        "one, and their recall: the submaps that see again at least 3 true landmarks of an older, non-consecutive "
        "one and got a correct closure, ÷ those submaps); *false kidnaps*: kidnaps detected (no dataset here has one; the EKF has no detector).",
        "",
        "## Random worlds: summary",
        "",
        markdown_table(report["world_summary"], SUMMARY_COLUMNS),
        "",
        "Issue 11's criteria over the random worlds (median ≤ 1.1×, worst ≤ 1.5×, no false kidnap):",
        "",
        *[f"- {line}" for line in report["done_when"]],
        "",
        "## Real datasets (ids withheld)",
        "",
        markdown_table(real_rows, RUN_COLUMNS) if real_rows else "(not run)",
        "",
        *[f"- {n}" for n in report["real_notes"]],
        "",
        "## Every random world",
        "",
        markdown_table(report["worlds"], WORLD_COLUMNS) if report["worlds"] else "(not run)",
        "",
    ]
    failures = [r for r in report["rows"] if r["status"] != "ok"]
    if failures:
        lines += ["## Failed runs", ""] + [f"- {r['dataset']} `{r['method']}`: {r['status']}" for r in failures] + [""]
    if report.get("figure"):
        lines += ["## Figure", "", f"![generalisation]({report['figure']})", ""]
    lines += [
        "## Machine", "", cpus_line(info),
        f"- {versions_text(info)}, gtsam {info.get('gtsam')}, BLAS: {'; '.join(info['blas']) or 'unknown'} "
        "(one thread during each run)",
        f"- load average (1, 5, 15 min) {load_text(info)}",
        f"- total wall time of the benchmark: {report['total_wall_s']:.0f} s "
        f"({report['cached_batches']} batch references from the cache)",
        "",
    ]
    path.write_text("\n".join(lines))


def real_notes(rows: list[dict[str, Any]], real: list[Real]) -> list[str]:
    notes = ["`batch/known` on MRCLAM starts from an iSAM2 pass (`initialisation = isam2`): from dead reckoning "
             "LM stops at its iteration limit far from the optimum (`benchmarks/datasets.py`)."]
    for entry in real:
        first = next((r for r in rows if r["dataset"] == entry.key and r.get("steps") is not None), None)
        if first is not None and first.get("load_warnings"):
            notes.append(f"{entry.title}, loader: " + " / ".join(first["load_warnings"][:3]))
    for r in rows:
        if r["kind"] == "real" and _ok(r) and r.get("estimator_warnings"):
            notes.append(f"{r['dataset']} `{r['method']}` warnings: " + "; ".join(r["estimator_warnings"][:3]))
    return notes


def plot(path: Path, report: dict[str, Any]) -> None:
    """Left: ratio per world and method (log axis, the 1.1 and 1.5 lines; a failed run on top);
    middle: the real datasets with truth; right: those without (distance to batch, GPS ATE)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.ticker import FuncFormatter, LogLocator

    labels = [m[0] for m in METHODS]
    markers = dict(zip(labels, ("o", "s", "^")))
    colours = dict(zip(labels, ("tab:blue", "tab:orange", "tab:green")))
    plain = FuncFormatter(lambda v, _: f"{v:g}")
    fig, axes = plt.subplots(1, 3, figsize=(17, 5.2), gridspec_kw={"width_ratios": [2.4, 1.2, 0.8]})

    def log_axis(ax, lines: bool) -> None:
        ax.set_yscale("log")
        ax.yaxis.set_major_locator(LogLocator(subs=(1.0, 2.0, 5.0)))
        ax.yaxis.set_major_formatter(plain)
        ax.yaxis.set_minor_formatter(FuncFormatter(lambda v, _: ""))
        if lines:
            low, high = ax.get_ylim()
            ax.set_ylim(min(low, 0.8), max(high, 2.0))
            for line in RATIO_LINES:
                ax.axhline(line, color="grey", ls="--", lw=0.8)
                ax.text(0.005, line, f"{line}×", transform=ax.get_yaxis_transform(), va="bottom", fontsize=8,
                        color="grey")

    worlds = report["worlds"]
    ax = axes[0]
    values = [w[f"ratio:{m}"] for w in worlds for m in labels if _finite(w.get(f"ratio:{m}"))]
    top = max(values + [2.0]) * 1.5
    for i, label in enumerate(labels):
        xs = [n + (i - 1) * 0.22 for n in range(len(worlds))]
        ys = [w[f"ratio:{label}"] for w in worlds]
        ax.scatter([x for x, y in zip(xs, ys) if _finite(y)], [y for y in ys if _finite(y)], marker=markers[label],
                   color=colours[label], label=label, s=22)
        failed = [x for x, y in zip(xs, ys) if y is not None and not _finite(y)]
        if failed:
            ax.scatter(failed, [top] * len(failed), marker="x", color=colours[label], s=40,
                       label=f"{label}: failed / killed")
    log_axis(ax, lines=True)
    ax.set_xticks(range(len(worlds)), [w["dataset"].removeprefix("world") for w in worlds], fontsize=7)
    ax.set_xlabel("random world (seed)")
    ax.set_ylabel("ATE ÷ known-id batch ATE")
    ax.set_title(f"{len(worlds)} random worlds, unknown association")
    ax.legend(fontsize=8, loc="upper left", bbox_to_anchor=(0.0, -0.12), ncol=6, frameon=False)

    titles = {e["key"]: e["title"] for e in report["real"]}
    for ax, truth in ((axes[1], True), (axes[2], False)):
        keys = [e["key"] for e in report["real"] if e["truth"] == truth]
        for i, label in enumerate(labels):
            xs, ys = [], []
            for n, key in enumerate(keys):
                row = next((r for r in report["rows"] if r["dataset"] == key and r["method"] == label), None)
                value = headline(row)[1] if _ok(row) else None
                if value is not None and value > 0:
                    xs.append(n + (i - 1) * 0.22)
                    ys.append(value)
            ax.scatter(xs, ys, marker=markers[label], color=colours[label], s=26)
        log_axis(ax, lines=truth)
        ax.set_xticks(range(len(keys)), [titles[k] for k in keys], rotation=35, ha="right", fontsize=8)
        ax.set_title("Real datasets, ids withheld:\nATE ÷ known-id batch ATE" if truth else
                     "Without truth: to batch [m]\n(raw Victoria Park: ATE vs GPS [m])", fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    parser = benchmark_parser(__doc__, __file__, f"{len(QUICK_SEEDS)} small worlds and {len(QUICK_REAL)} truncated real datasets")
    parser.add_argument("--seeds", type=int, nargs="+", metavar="SEED",
                        help=f"random worlds {default_text('0 … 29', QUICK_SEEDS)}")
    parser.add_argument("--max-steps", type=int, metavar="N",
                        help=f"step cap of a random world {default_text(MAX_STEPS, QUICK_MAX_STEPS)}")
    parser.add_argument("--max-landmarks", type=int, metavar="N",
                        help=f"landmark cap of a random world {default_text(MAX_LANDMARKS, QUICK_MAX_LANDMARKS)}")
    parser.add_argument("--only", choices=("real", "worlds"), help="run only the real datasets or only the worlds")
    parser.add_argument("--timeout", type=float, default=DEFAULT_TIMEOUT, metavar="SECONDS",
                        help=f"a run on a real dataset is killed after this {default_text(f'{DEFAULT_TIMEOUT:.0f}')}")
    parser.add_argument("--world-timeout", type=float, default=DEFAULT_WORLD_TIMEOUT, metavar="SECONDS",
                        help=f"a run on a random world is killed after this "
                             f"{default_text(f'{DEFAULT_WORLD_TIMEOUT:.0f}')}")
    parser.add_argument("--workers", type=int, default=DEFAULT_WORKERS,
                        help=f"runs at a time {default_text(DEFAULT_WORKERS)}")
    parser.add_argument("--no-cache", action="store_true",
                        help="recompute the batch references (the cache keeps the new ones)")
    add_child_options(parser)
    args = parser.parse_args(argv)
    if serve_child(args, measure):  # one run, inside the fresh subprocess
        return 0
    if args.workers < 1:
        parser.error("--workers must be at least 1")

    from submap_slam.datasets import data_dir
    from submap_slam.datasets.random_worlds import draw_parameters

    seeds = list(args.seeds if args.seeds is not None else (QUICK_SEEDS if args.quick else SEEDS))
    max_steps = args.max_steps or (QUICK_MAX_STEPS if args.quick else MAX_STEPS)
    max_landmarks = args.max_landmarks or (QUICK_MAX_LANDMARKS if args.quick else MAX_LANDMARKS)
    real = [e for e in REAL if not args.quick or e.key in QUICK_REAL]
    missing = [e.key for e in real if e.spec != "vp" and not (data_dir() / e.spec.partition(":")[2].split("#")[0]).exists()]
    real = [e for e in real if e.key not in missing]
    if args.only == "worlds":
        real = []
    if args.only == "real":
        seeds = []
    args.out.mkdir(parents=True, exist_ok=True)
    cache_dir = args.out / "generalisation_cache"
    info = machine_info(gtsam=True)
    t_start = time.perf_counter()
    with tempfile.TemporaryDirectory() as tmp_name:
        tmp = Path(tmp_name)
        todo = jobs(real, seeds, args.quick, max_steps, max_landmarks, tmp, cache_dir, args.no_cache)
        print(f"generalisation: {len(real)} real datasets, {len(seeds)} random worlds, {len(todo)} runs, "
              f"{args.workers} at a time; time limit {args.timeout:.0f} s a real run, {args.world_timeout:.0f} s a "
              f"world run; {info['cpu_count']} CPUs, "
              f"load {fmt_load(info['load_average_start'])}" + (f"; missing: {', '.join(missing)}" if missing else ""),
              flush=True)
        rows: list[dict[str, Any]] = []
        with concurrent.futures.ThreadPoolExecutor(max_workers=args.workers) as pool:
            futures = [pool.submit(run_job, job, args.timeout if job.kind == "real" else args.world_timeout)
                       for job in todo]
            for future in concurrent.futures.as_completed(futures):
                row = future.result()
                rows.append(row)
                what = (f"ATE {row['ate']:.3f} m" if _finite(row.get("ate")) else
                        f"ATE vs GPS {row['ate_reference']:.2f} m" if _finite(row.get("ate_reference")) else "")
                extra = (f", {row['kidnaps_detected']} kidnaps" if row.get("kidnaps_detected") else "") + \
                        (" (cached)" if row.get("cached") else "")
                print(f"  {row['dataset']:11s} {row['method']:12s}: "
                      + (f"{row['steps']} steps, {row['total_time']:.1f} s, {what}{extra}" if _ok(row) else row["status"])
                      + f" [{time.perf_counter() - t_start:.0f} s]", flush=True)
        keys = [e.key for e in real] + [f"world{s}" for s in seeds]
        labels = [BATCH_LABEL] + [m[0] for m in METHODS]
        rows.sort(key=lambda r: (keys.index(r["dataset"]), labels.index(r["method"])))
        add_references(rows, tmp)
    parameters = {f"world{s}": draw_parameters(s, max_steps, max_landmarks).model_dump() for s in seeds}
    summary = summarise_worlds(rows)
    info["load_average_end"] = load_average()
    total_wall = time.perf_counter() - t_start
    report = {
        "settings": {"quick": args.quick, "seeds": seeds, "max_steps": max_steps, "max_landmarks": max_landmarks,
                     "timeout": args.timeout, "world_timeout": args.world_timeout, "workers": args.workers, "methods": [m[0] for m in METHODS],
                     "method_configs": {m[0]: {"method": m[1], "config": m[2]} for m in METHODS},
                     "data_dir": data_dir().name, "missing": missing, "batch_cache_refreshed": args.no_cache},
        "machine": info,
        "real": [{"key": e.key, "title": e.title, "spec": e.spec, "truth": e.truth, "batch": e.batch,
                  "batch_config": e.batch_config} for e in real],
        "world_parameters": parameters,
        "world_summary": summary,
        "done_when": done_when(summary) if seeds else [],
        "worlds": world_rows(rows, parameters),
        "real_notes": real_notes(rows, real),
        "rows": rows,
        "cached_batches": sum(1 for r in rows if r.get("cached")),
        "total_wall_s": total_wall,
        "figure": "generalisation.png",
    }
    plot(args.out / "generalisation.png", report)
    write_markdown(args.out / "generalisation.md", report)
    write_json(args.out / "generalisation.json", report, indent=1)
    from submap_slam.reporting.tables import markdown_table

    if seeds:
        print("\n" + markdown_table(summary, SUMMARY_COLUMNS) + "\n\n" + "\n".join(report["done_when"]))
    if real:
        titles = {e.key: e.title for e in real}
        print("\n" + markdown_table([_display(r, titles) for r in rows if r["kind"] == "real"], RUN_COLUMNS))
    print(f"\ntotal wall time: {total_wall:.0f} s; wrote {args.out / 'generalisation.md'}, "
          f"{args.out / 'generalisation.json'}, {args.out / 'generalisation.png'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
