#!/usr/bin/env python
"""Cost of submap SLAM against the size of the map, beside the plain EKF-SLAM baseline.

For each world size ``n`` the script simulates the procedural road-lattice world
(``simulate(ProceduralWorldConfig(n_landmarks=n, n_steps=..., **WORLD), seed)``) and runs, each
in a fresh subprocess of this script, with known data association:

- ``ekf``: ``runner.run("ekf", dataset, {"association": {"mode": "known"}})``, while it fits the
  budget (``--ekf-budget``);
- ``submap/pose_graph`` and ``submap/joint``: ``runner.run("submap", dataset, {"local":
  {"association": {"mode": "known"}}, "fusion": ...})`` (every other setting at its default);
- ``submap/joint, solve every 10``: the same ``joint`` with ``update_every=10`` (the global
  iSAM2 solve every 10 closures instead of at each: in ``joint`` mode its cost grows with the map);
- ``dc``: ``runner.run("dc", dataset, {"local": {"association": {"mode": "known"}}})``, Divide and
  Conquer SLAM over the same local EKF maps (the binary tree of EKF map joins), up to
  ``MAX_LANDMARKS["dc"]`` landmarks: its dense covariance of the whole map does not fit at 10,000.

It reports per-step wall time (median and worst, from ``Result.step_times``), total time
(``Result.total_time``: steps plus ``finalize``), the peak resident memory of the run's
subprocess (``VmHWM``: :func:`submap_slam.bench.peak_rss_mb`), the ATE (``evaluation.evaluate``)
and the landmark count, the exponent of the total time against the world's landmarks (log-log
least squares over the completed worlds of at least ``FIT_FROM`` landmarks: 3 is expected for the
EKF, 2 for dc), and, for the submap methods, the three headline ratios of the issue:

1. submap median step time at the largest size ÷ at the smallest (target ≤ 1.5);
2. EKF median step time ÷ submap median step time at ~2,000 landmarks (target ≥ 20);
3. total time of the 10,000-landmark, 100,000-step world (target < 600 s on 2 cores).

The world (``WORLD``) is the EKF benchmark's (``benchmarks/ekf_scaling.py``: a fast robot and a
dense band of landmarks, ~12.7 detections per step) with a 0.1 s control interval (1.5 m per
step, each landmark seen ~16 times per drive-by), so that one pass of the route of every world
is 8-10 steps per landmark and one pass of the 10,000-landmark world is ~103,000 steps. Steps:
one pass of the route (``n_steps=None``); worlds of 10,000 landmarks and more run
``n_steps = 10·n`` (100,000 for 10,000: 97 % of one pass, every landmark seen), the issue's target.

The EKF is O(n²) per step: a full pass of the 2,000-landmark world would take ~20 minutes. EKF
runs stop at the first size whose run exceeds the budget, and a size whose predicted time (the
previous EKF run scaled by (landmarks² · steps)) exceeds it is skipped. Ratio (2) is measured on
a *comparison world* instead: the largest world truncated at the first step where the landmarks
seen so far reach ~2,000 (the EKF's map then holds ~2,000 landmarks); every method runs it,
and the ratio is the EKF's median step time over the last 10 % of those steps (map ≈ 1,800-2,000
landmarks) over the submap method's median over the same run.

A submap run is killed after ``--timeout`` seconds (default 600, the issue's target); a killed run
reports what it had done (its progress file: steps, phase, step statistics so far). After a
killed run, or when the previous two sizes predict one over the timeout, larger sizes of that
method are skipped, except the largest (the target world), which always runs.

Run from the repository root::

    python benchmarks/scaling.py            # full run, 20-40 minutes on 2 cores
    python benchmarks/scaling.py --quick    # smoke run, 2 small sizes, under a minute (writes to --out too)
    python benchmarks/scaling.py --render benchmarks/results/scaling.json   # outputs again, no run

To measure a fixed version of the library while it is being edited, run against an exported
snapshot: ``git archive HEAD submap_slam | tar -x -C /tmp/snap`` and
``SUBMAP_SLAM_COMMIT=$(git rev-parse --short HEAD) PYTHONPATH=/tmp/snap python benchmarks/scaling.py``;
every row records a hash of the library sources it imported, and the notes warn when they differ.

Outputs (``--out``, default ``benchmarks/results``): ``scaling.md``, ``scaling.json``, ``scaling.png``.
"""

from __future__ import annotations

import json
import math
import os
import re
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

from submap_slam.bench import (SCALING_WORLD, add_child_options, benchmark_parser, cpu_seconds, cpus_line, default_text,
                               first_steps, fmt_load,
                               json_safe, load_average, load_text, machine_info, peak_rss_mb, run_child, serve_child,
                               time_cpu_of_steps, versions_text, write_json)

SIZES = (100, 300, 1000, 2000, 3000, 10000)
QUICK_SIZES = (100, 200)
COMPARE_LANDMARKS, QUICK_COMPARE_LANDMARKS = 2000, 150
LONG_WORLD = 10_000  # from this size on, n_steps = STEPS_PER_LANDMARK · n (the issue's 10k / 100k world)
STEPS_PER_LANDMARK = 10
TARGETS = {"step_ratio_max": 1.5, "ekf_ratio_min": 20.0, "target_total_s": 600.0}
LATE_FRACTION = 0.1
PROGRESS_EVERY_S = 5.0

WORLD: dict[str, Any] = SCALING_WORLD  # ekf_scaling.py's world with dt = 0.1 s: 15 m/s · 0.1 s = 1.5 m per step

METHODS: list[tuple[str, str, dict[str, Any]]] = [  # (label, registry name, configuration)
    ("ekf", "ekf", {"association": {"mode": "known"}}),
    ("submap/pose_graph", "submap", {"local": {"association": {"mode": "known"}}, "fusion": "pose_graph"}),
    ("submap/joint", "submap", {"local": {"association": {"mode": "known"}}, "fusion": "joint"}),
    ("submap/joint, solve every 10", "submap", {"local": {"association": {"mode": "known"}}, "fusion": "joint", "update_every": 10}),
    ("dc", "dc", {"local": {"association": {"mode": "known"}}}),
]
# Largest world a method runs (the comparison world excepted). dc keeps one dense covariance of the
# whole map and a join copies it a few times: 1.5 GB peak RSS at 1,623 landmarks and a total time
# growing as ~n^1.9 (benchmarks/results/dc.md); at 10,000 landmarks (a state of ~29,000 numbers,
# 6.7 GB per copy) it fits neither the memory nor the time limit.
MAX_LANDMARKS: dict[str, int] = {"dc": 3000}
FIT_FROM = 300  # the total-time exponent is fitted over the completed worlds of at least this many landmarks

COLUMNS = [
    ("method", "method", ""),
    ("world_label", "world", ""),
    ("world_landmarks", "landmarks in world", "d"),
    ("landmarks", "landmarks in map", "d"),
    ("steps", "steps", "d"),
    ("step_median_ms", "median step [ms]", ".3f"),
    ("step_max_ms", "worst step [ms]", ".1f"),
    ("total_label", "total [s]", ""),
    ("peak_rss_mb", "peak RSS [MB]", ".0f"),
    ("ate_m", "ATE [m]", ".3f"),
    ("status_short", "status", ""),
]

DETAIL_COLUMNS = [
    ("method", "method", ""),
    ("world_label", "world", ""),
    ("late_median_ms", "late median step [ms]", ".3f"),
    ("step_cpu_median_ms", "median step CPU [ms]", ".3f"),
    ("step_p99_ms", "p99 step [ms]", ".1f"),
    ("cpu_share", "CPU/wall", ".2f"),
    ("submaps", "submaps (dc: local maps)", "d"),
    ("loop_factors", "loop factors (pose graph)", "d"),
    ("closure_early_ms", "closure, first 10 % [ms]", ".1f"),
    ("closure_late_ms", "closure, last 10 % [ms]", ".1f"),
    ("update_early_ms", "graph update, first 10 % [ms]", ".1f"),
    ("update_late_ms", "graph update, last 10 % [ms]", ".1f"),
    ("steps_phase_s", "steps [s]", ".1f"),
    ("finalize_s", "finalize [s]", ".1f"),
    ("finalize_batch_s", "batch LM [s]", ".1f"),
    ("finalize_marginals_s", "covariances [s]", ".1f"),
    ("finalize_smoothing_s", "path smoothing [s]", ".1f"),
]


def steps_for(n: int) -> int | None:
    """``n_steps`` of the world of ``n`` landmarks: one pass of the route, or 10·n from 10,000 on."""
    return STEPS_PER_LANDMARK * n if n >= LONG_WORLD else None


# --------------------------------------------------------------------------- one run (child)


def library_fingerprint() -> dict[str, Any]:
    """Where ``submap_slam`` was imported from (``source``: this repository, or an exported
    snapshot — no machine path is recorded), a hash of its sources and, when it is a git
    checkout, the commit and whether the package differs from it (read-only git queries). Every row
    carries it, so that a library edited while the benchmark runs shows up as rows with different
    hashes. ``SUBMAP_SLAM_COMMIT`` names the commit of an exported snapshot (``git archive``)."""
    import hashlib

    import submap_slam

    root = Path(submap_slam.__file__).resolve().parent
    digest = hashlib.sha256()
    for f in sorted(root.rglob("*.py")):
        digest.update(str(f.relative_to(root)).encode())
        digest.update(f.read_bytes())
    repository = Path(__file__).resolve().parents[1]
    source = "this repository" if root.is_relative_to(repository) else "an exported snapshot"
    out: dict[str, Any] = {"source": source, "sha256": digest.hexdigest()[:16],
                           "commit": os.environ.get("SUBMAP_SLAM_COMMIT")}
    try:
        git = ["git", "-C", str(root.parent)]
        top = subprocess.run([*git, "rev-parse", "--show-toplevel"], capture_output=True, text=True, check=True).stdout.strip()
        if Path(top).resolve() == root.parent.resolve():
            out["commit"] = subprocess.run([*git, "rev-parse", "--short", "HEAD"], capture_output=True, text=True,
                                           check=True).stdout.strip()
            out["dirty"] = bool(subprocess.run([*git, "status", "--porcelain", "--", root.name], capture_output=True,
                                               text=True, check=True).stdout.strip())
    except (OSError, subprocess.CalledProcessError):
        pass
    return out


def _truncate(dataset, landmarks: int):
    """``dataset`` cut after the first step at which ``landmarks`` distinct landmarks have been seen."""
    seen: set[int] = set()
    for k, step in enumerate(dataset.steps):
        seen.update(int(i) for i in step.observations.landmark_id.tolist() if i >= 0)
        if len(seen) >= landmarks:
            break
    return first_steps(dataset, k + 1)


class _Recorder:
    """Wraps an estimator's methods (on the instance: the library is untouched) to time its steps,
    its submap closures, its graph updates and the parts of ``finalize``, and writes a progress
    file every few seconds so that a run killed at its time limit still says how far it got."""

    def __init__(self, estimator, progress_path: Path | None, total_steps: int):
        self.est = estimator
        self.path = progress_path
        self.total_steps = total_steps
        self.wall: list[float] = []
        self.cpu = time_cpu_of_steps(estimator)  # innermost wrapper: thread CPU time per step
        self.closures: list[tuple[int, float, str]] = []  # (step, wall s, phase)
        self.updates: list[tuple[int, float, str]] = []
        self.finalize_parts: dict[str, float] = {}
        self.phase = "steps"
        self.t0 = time.perf_counter()
        self._last_write = 0.0
        self._wrap_process()
        if hasattr(estimator, "_close"):
            self._wrap_closure()
        self._wrap_finalize()

    def _wrap_process(self):
        process = self.est.process

        def timed(step):
            t0 = time.perf_counter()
            try:
                labels = process(step)
            except BaseException:  # the progress file then names the step that failed
                self.failed_at = len(self.wall) + 1
                self.write()
                raise
            t1 = time.perf_counter()
            self.wall.append(t1 - t0)
            if t1 - self._last_write > PROGRESS_EVERY_S:
                self.write()
            return labels

        self.est.process = timed

    def _wrap_closure(self):
        """Time each closing (``_close``: for ``submap`` the local map extraction, matching and graph
        update; for ``dc`` the local map's closing and the joins it triggers), the global graph's
        iSAM2 updates and the parts of ``submap``'s ``finalize``."""
        est = self.est
        close = est._close

        def timed_close(*args, **kwargs):
            t0 = time.perf_counter()
            close(*args, **kwargs)
            self.closures.append((len(self.wall), time.perf_counter() - t0, self.phase))

        est._close = timed_close
        graph = getattr(est, "fusion", None)
        if graph is not None and hasattr(graph, "update"):
            update = graph.update

            def timed_update():
                t0 = time.perf_counter()
                update()
                self.updates.append((len(self.wall), time.perf_counter() - t0, self.phase))

            graph.update = timed_update
            for name, key in (("solve", "batch"), ("covariances", "marginals")):
                if hasattr(graph, name):
                    setattr(graph, name, self._timed_part(getattr(graph, name), key))
        for name, key in (("_smooth", "smoothing"),):
            if hasattr(est, name):
                setattr(est, name, self._timed_part(getattr(est, name), key))

    def _timed_part(self, fn, key):
        def timed(*args, **kwargs):
            t0 = time.perf_counter()
            try:
                return fn(*args, **kwargs)
            finally:
                self.finalize_parts[key] = self.finalize_parts.get(key, 0.0) + time.perf_counter() - t0
                if time.perf_counter() - self._last_write > PROGRESS_EVERY_S:
                    self.write()

        return timed

    def _wrap_finalize(self):
        finalize = self.est.finalize

        def timed():
            self.phase = "finalize"
            self.steps_phase_s = time.perf_counter() - self.t0
            self.write()
            try:
                finalize()
            except BaseException:
                self.failed_at = "finalize"
                self.write()
                raise
            self.phase = "done"

        self.est.finalize = timed

    def summary(self) -> dict[str, Any]:
        """Statistics of what has been recorded so far (also for a run killed part-way)."""
        import numpy as np

        out: dict[str, Any] = {**getattr(self, "extra", {}), "phase": self.phase, "steps_done": len(self.wall), "steps_total": self.total_steps,
                               "elapsed_s": time.perf_counter() - self.t0, "peak_rss_mb": peak_rss_mb()}
        if self.wall:
            wall, cpu = np.array(self.wall), np.array(self.cpu[: len(self.wall)])
            late = max(1, round(LATE_FRACTION * len(wall)))
            out.update(step_median_ms=1e3 * float(np.median(wall)), step_max_ms=1e3 * float(wall.max()),
                       step_p99_ms=1e3 * float(np.percentile(wall, 99)),
                       late_median_ms=1e3 * float(np.median(wall[-late:])),
                       step_cpu_median_ms=1e3 * float(np.median(cpu)) if len(cpu) else None,
                       steps_wall_sum_s=float(wall.sum()))
        out["steps_phase_s"] = getattr(self, "steps_phase_s", None)
        out["failed_at"] = getattr(self, "failed_at", None)
        for name, series in (("closure", self.closures), ("update", self.updates)):
            during = np.array([t for _, t, phase in series if phase == "steps"])
            out[f"{name}s_during_steps"] = int(len(during))
            if len(during):
                q = max(1, round(LATE_FRACTION * len(during)))
                out[f"{name}_early_ms"] = 1e3 * float(np.median(during[:q]))
                out[f"{name}_late_ms"] = 1e3 * float(np.median(during[-q:]))
                out[f"{name}_max_ms"] = 1e3 * float(during.max())
                out[f"{name}_sum_s"] = float(during.sum())
        out.update({f"finalize_{k}_s": v for k, v in self.finalize_parts.items()})
        return out

    def write(self):
        self._last_write = time.perf_counter()
        if self.path is None:
            return
        tmp = self.path.with_suffix(".tmp")
        tmp.write_text(json.dumps(json_safe(self.summary())))
        os.replace(tmp, self.path)


def measure(spec: dict[str, Any], progress_path: Path | None) -> dict[str, Any]:
    """One method on one world (``spec``: method label, landmark target, steps, truncation)."""
    import numpy as np

    from submap_slam import evaluation, runner
    from submap_slam.datasets import ProceduralWorldConfig, simulate
    from submap_slam.estimators import EstimatorSetup, make_estimator

    label, name, config = next(m for m in METHODS if m[0] == spec["method"])
    t0 = time.perf_counter()
    world_kw = spec.get("world", WORLD)  # fixed by the parent when the benchmark starts
    world = ProceduralWorldConfig(n_landmarks=spec["n"], n_steps=spec["n_steps"], **world_kw)
    dataset = simulate(world, spec["seed"])
    if spec.get("truncate_landmarks"):
        dataset = _truncate(dataset, spec["truncate_landmarks"])
    simulate_s = time.perf_counter() - t0
    seen = {int(i) for s in dataset.steps for i in s.observations.landmark_id.tolist() if i >= 0}
    rss_before = peak_rss_mb()

    estimator = make_estimator(name, EstimatorSetup.from_dataset(dataset), config)
    rec = _Recorder(estimator, progress_path, len(dataset.steps))
    rec.extra = {"world": dataset.name, "world_landmarks": int(len(dataset.truth.landmarks)),
                 "landmarks_seen": len(seen), "library": library_fingerprint()}
    cpu0, w0 = cpu_seconds(), time.perf_counter()
    result = runner.run(estimator, dataset)  # one BLAS thread, runner.run's default
    run_wall, run_cpu = time.perf_counter() - w0, cpu_seconds() - cpu0
    peak_rss = peak_rss_mb()
    scores = evaluation.evaluate(result, dataset)

    st = result.step_times
    late = max(1, round(LATE_FRACTION * len(st)))
    diag = result.diagnostics
    row = {
        **spec,
        "world": dataset.name,
        "world_landmarks": int(len(dataset.truth.landmarks)),
        "landmarks_seen": len(seen),
        "landmarks": int(len(result.landmarks)),
        "steps": int(len(st)),
        "detections_per_step": float(np.mean([len(s.observations) for s in dataset.steps])),
        "step_median_ms": 1e3 * float(np.median(st)),
        "step_p95_ms": 1e3 * float(np.percentile(st, 95)),
        "step_p99_ms": 1e3 * float(np.percentile(st, 99)),
        "step_max_ms": 1e3 * float(np.max(st)),
        "late_median_ms": 1e3 * float(np.median(st[-late:])),
        "step_cpu_median_ms": 1e3 * float(np.median(rec.cpu)),
        "late_cpu_median_ms": 1e3 * float(np.median(rec.cpu[-late:])),
        "total_time_s": float(result.total_time),
        "finalize_s": float(result.finalize_time),
        "run_wall_s": run_wall,
        "cpu_share": run_cpu / run_wall,
        "simulate_s": simulate_s,
        "rss_before_run_mb": rss_before,
        "peak_rss_mb": peak_rss,
        "ate_m": float(scores["ate"]),
        "landmark_rmse_m": float(scores["landmark_rmse"]),
        "status": "ok",
        "library": library_fingerprint(),
    }
    summary = rec.summary()
    for key in ("steps_phase_s", "closures_during_steps", "closure_early_ms", "closure_late_ms", "closure_max_ms",
                "closure_sum_s", "update_early_ms", "update_late_ms", "update_max_ms", "update_sum_s"):
        row[key] = summary.get(key)
    row.update({k: v for k, v in summary.items() if k.startswith("finalize_") and k.endswith("_s")})
    if name == "dc":
        row["submaps"] = int(diag.get("local_maps", 0))
        row["joins"] = int(diag.get("joins", 0))
    if name == "submap":
        row["submaps"] = int(diag.get("submaps", 0))
        row["loop_factors"] = int(diag.get("loop_accepted", 0))
        row["time_matching_s"] = float(diag.get("time_matching", float("nan")))
        row["time_fusion_s"] = float(diag.get("time_fusion", float("nan")))
        row["warnings"] = diag.get("warnings", "")
    if spec["n_steps"] is not None and not spec.get("truncate_landmarks"):  # after the peak RSS was read
        row["one_pass_steps"] = len(simulate(ProceduralWorldConfig(n_landmarks=spec["n"], **world_kw), spec["seed"]).steps)
    elif not spec.get("truncate_landmarks"):
        row["one_pass_steps"] = row["steps"]
    return row


# --------------------------------------------------------------------------- driver (parent)


def run_method(spec: dict[str, Any], timeout: float) -> dict[str, Any]:
    """:func:`measure` in a fresh interpreter (its own memory high-water mark), killed at ``timeout``;
    a killed or failed run reports what its progress file says it had done."""
    child = run_child(__file__, spec, timeout, progress=True, label=f"{spec['method']} n={spec['n']}")
    if child.returncode == 0:
        row = child.row
    else:
        row = dict(spec)
        if child.timed_out:
            row["status"] = f"killed at {timeout:.0f} s"
        else:
            sys.stderr.write(child.stderr)
            row.update(returncode=child.returncode, stderr_tail=child.stderr[-4000:])
        done = child.progress
        if done is not None:
            row.update({k: v for k, v in done.items() if k not in ("elapsed_s",)})
            row["steps"] = done.get("steps_done")
            if child.timed_out:
                row["status"] += (f" ({done['phase']}; {done['steps_done']}/{done['steps_total']} steps)"
                                  if done.get("phase") == "steps" else f" (in {done.get('phase')}, all steps done)")
    row["child_wall_s"] = child.wall_s
    if "stderr_tail" in row:
        _failure_status(row)
    return row


def _error_line(text: str) -> str | None:
    """The exception of a Python traceback, its message lines joined (GTSAM's span several lines)."""
    lines = text.splitlines()
    start = max((i for i, ln in enumerate(lines) if re.match(r"^[A-Za-z_][\w.]*(Error|Exception|Interrupt)\b", ln)),
                default=None)
    if start is None:
        return next((ln.strip() for ln in reversed(lines) if ln.strip()), None)
    message = [lines[start].strip()]
    for ln in lines[start + 1:]:
        if not ln.strip():
            if len(message) > 1:
                break
            continue
        message.append(ln.strip())
    return " ".join(message)[:200]


def _failure_status(row: dict[str, Any]) -> None:
    """``status`` and ``error`` of a run whose subprocess failed, from its stderr and progress file."""
    row["error"] = _error_line(row.get("stderr_tail", ""))
    if row.get("phase") == "steps":
        step = (f"at step {row['failed_at']}" if isinstance(row.get("failed_at"), int)
                else f"after step {row['steps_done']} (its last progress report)")
        where = f"in steps, {step} of {row['steps_total']}"
    else:
        where = f"in {row['phase']}" if row.get("phase") else ""
    after = f" after {row['child_wall_s']:.0f} s" if row.get("child_wall_s") else ""
    row["status"] = f"failed {where}{after}: {row['error']}"


def _label_world(row: dict[str, Any]) -> str:
    if row.get("truncate_landmarks"):
        return f"{row['n']} trunc. @{row['truncate_landmarks']}"
    return str(row["n"])


def _short_status(row: dict[str, Any]) -> None:
    """``status_short`` for the main table: a failure without its error message (kept in the notes)."""
    status = str(row.get("status", ""))
    row["status_short"] = status.split(": ")[0] + " (see notes)" if status.startswith("failed") else status


def _finish(row: dict[str, Any], timeout: float) -> dict[str, Any]:
    row["world_label"] = _label_world(row)
    _short_status(row)
    if row.get("status") == "ok":
        row["total_label"] = f"{row['total_time_s']:.1f}"
    elif str(row.get("status", "")).startswith("killed"):
        row["total_label"] = f"> {timeout:.0f}"
    else:
        row["total_label"] = None
    return row


def _predict(prev: list[dict[str, Any]], n: int, steps: int | None, ekf: bool) -> float | None:
    """Predicted total time of the next size from the completed ones of one method."""
    ok = [r for r in prev if r.get("status") == "ok"]
    if not ok:
        return None
    last = ok[-1]
    if ekf:  # O(n²) per step: scale by landmarks² · steps (steps ~ one pass ∝ n when not given)
        est_steps = steps if steps is not None else last["steps"] * n / last["world_landmarks"]
        return last["total_time_s"] * (n / last["world_landmarks"]) ** 2 * est_steps / last["steps"]
    if len(ok) < 2:
        return None
    a, b = ok[-2], ok[-1]
    alpha = max(1.0, math.log(b["total_time_s"] / a["total_time_s"]) / math.log(b["n"] / a["n"]))
    return b["total_time_s"] * (n / b["n"]) ** alpha


def total_exponents(rows: list[dict[str, Any]]) -> dict[str, dict[str, Any]]:
    """Per method, the log-log least-squares slope of the total time against the world's landmarks
    over its completed (untruncated) worlds of at least ``FIT_FROM`` landmarks (three or more)."""
    import numpy as np

    out = {}
    for label, _, _ in METHODS:
        done = [r for r in rows if r["method"] == label and r.get("status") == "ok" and not r.get("truncate_landmarks")
                and r["world_landmarks"] >= FIT_FROM]
        if len(done) >= 3:
            x = np.log([r["world_landmarks"] for r in done])
            y = np.log([r["total_time_s"] for r in done])
            out[label] = {"exponent": float(np.polyfit(x, y, 1)[0]), "landmarks": [r["world_landmarks"] for r in done]}
    return out


def exponent_notes(rows: list[dict[str, Any]]) -> list[str]:
    fits = total_exponents(rows)
    if not fits:
        return []
    return ["Total time ∝ n^k (log-log least squares over the completed worlds of ≥ " f"{FIT_FROM} landmarks): "
            + "; ".join(f"`{label}` k = {f['exponent']:.2f} ({', '.join(map(str, f['landmarks']))})"
                        for label, f in fits.items()) + "."]


def _ratio(num, den):
    return num / den if num is not None and den not in (None, 0) else None


def headline(rows: list[dict[str, Any]], sizes: list[int], compare_n: int | None, timeout: float) -> dict[str, Any]:
    """The issue's three ratios (see the module docstring), per submap fusion mode."""
    out: dict[str, Any] = {}
    main = [r for r in rows if not r.get("truncate_landmarks")]
    for label, name, _ in METHODS:
        if name != "submap":
            continue
        mine = [r for r in main if r["method"] == label and r.get("step_median_ms") is not None]
        small = next((r for r in mine if r["n"] == min(sizes)), None)
        large = next((r for r in mine if r["n"] == max(sizes)), None)
        r1 = {"smallest_n": min(sizes), "largest_n": max(sizes),
              "smallest_ms": small and small["step_median_ms"], "largest_ms": large and large["step_median_ms"],
              "ratio": _ratio(large and large["step_median_ms"], small and small["step_median_ms"]),
              "cpu_ratio": _ratio(large and large.get("step_cpu_median_ms"), small and small.get("step_cpu_median_ms")),
              "largest_status": large and large["status"], "target_max": TARGETS["step_ratio_max"]}
        comp = [r for r in rows if r.get("truncate_landmarks")]
        ekf = next((r for r in comp if r["method"] == "ekf" and r.get("status") == "ok"), None)
        sub = next((r for r in comp if r["method"] == label and r.get("step_median_ms") is not None), None)
        r2 = {"world": ekf and ekf["world"], "ekf_map_landmarks": ekf and ekf["landmarks"],
              "ekf_late_median_ms": ekf and ekf["late_median_ms"], "ekf_median_ms": ekf and ekf["step_median_ms"],
              "submap_median_ms": sub and sub["step_median_ms"],
              "ratio": _ratio(ekf and ekf["late_median_ms"], sub and sub["step_median_ms"]),
              "cpu_ratio": _ratio(ekf and ekf.get("late_cpu_median_ms"), sub and sub.get("step_cpu_median_ms")),
              "target_min": TARGETS["ekf_ratio_min"], "compare_landmarks": compare_n}
        full = next((r for r in mine if r["n"] == compare_n), None)
        r2["submap_median_ms_full_world"] = full and full["step_median_ms"]
        r2["ratio_vs_full_world"] = _ratio(ekf and ekf["late_median_ms"], full and full["step_median_ms"])
        big = next((r for r in main if r["method"] == label and r["n"] == max(sizes)), None)
        r3 = {"n": max(sizes), "steps": big and big.get("n_steps"), "run_steps": big and big.get("steps"),
              "status": big and big["status"],
              "total_s": big and big.get("total_time_s"), "timeout_s": timeout,
              "target_s": TARGETS["target_total_s"],
              "met": (big is not None and big.get("status") == "ok" and big["total_time_s"] < TARGETS["target_total_s"])}
        out[label] = {"step_growth": r1, "ekf_over_submap": r2, "largest_total": r3}
    return out


def _fmt(v, fmt=".2f", none="n/a"):
    return none if v is None or (isinstance(v, float) and not math.isfinite(v)) else format(v, fmt)


def headline_lines(h: dict[str, Any]) -> list[str]:
    lines = []
    for label, r in h.items():
        g, e, t = r["step_growth"], r["ekf_over_submap"], r["largest_total"]
        ok1 = g["ratio"] is not None and g["ratio"] <= g["target_max"]
        ok2 = e["ratio"] is not None and e["ratio"] >= e["target_min"]
        lines.append(f"**{label}**")
        lines.append(
            f"1. median step at {g['largest_n']} ÷ at {g['smallest_n']} landmarks: "
            f"{_fmt(g['largest_ms'], '.3f')} / {_fmt(g['smallest_ms'], '.3f')} ms = **{_fmt(g['ratio'])}** "
            f"(CPU time: {_fmt(g['cpu_ratio'])}; target ≤ {g['target_max']}: {'met' if ok1 else 'MISSED' if g['ratio'] else 'not measured'})"
            + ("" if g["largest_status"] in (None, "ok") else f" — largest run {g['largest_status']}, median over the steps it completed"))
        lines.append(
            f"2. EKF ÷ submap median step at ~{e['compare_landmarks']} landmarks ({e['world'] or 'comparison world not run'}; "
            f"EKF map {e['ekf_map_landmarks']} landmarks, EKF median over its last 10 % of steps {_fmt(e['ekf_late_median_ms'], '.2f')} ms, "
            f"submap median {_fmt(e['submap_median_ms'], '.3f')} ms): **{_fmt(e['ratio'], '.1f')}** (CPU time: {_fmt(e['cpu_ratio'], '.1f')}; "
            f"against the submap median on the full {e['compare_landmarks']}-landmark world: {_fmt(e['ratio_vs_full_world'], '.1f')}; "
            f"target ≥ {e['target_min']:.0f}: {'met' if ok2 else 'MISSED' if e['ratio'] else 'not measured'})")
        status = t["status"] or ""
        total = (f"{t['total_s']:.0f} s" if status == "ok" else f"> {t['timeout_s']:.0f} s ({status})"
                 if status.startswith("killed") else f"did not finish — {status}" if status else "not run")
        steps = t["steps"] or (f"one-pass ({t['run_steps']})" if t.get("run_steps") else "one-pass")
        lines.append(f"3. total time of the {t['n']}-landmark, {steps}-step world: **{total}** "
                     f"(target < {t['target_s']:.0f} s: {'met' if t['met'] else 'MISSED' if t['status'] else 'not measured'})")
        lines.append("")
    return lines


def write_markdown(path: Path, table: str, detail: str, h, info, settings, notes: list[str], total_wall: float) -> None:
    w = ", ".join(f"{k}={v}" for k, v in WORLD.items())
    lines = [
        "# Submap SLAM and D&C SLAM vs plain EKF-SLAM: cost against map size",
        "",
        f"`python benchmarks/scaling.py{' --quick' if settings['quick'] else ''}` — every run in a fresh subprocess, "
        f"known data association, `simulate(ProceduralWorldConfig(n_landmarks=n, n_steps=..., {w}), seed={settings['seed']})`.",
        "",
        f"**Steps:** one pass of each world's route (`n_steps=None`, 8-10 steps per landmark); worlds of ≥ {LONG_WORLD} "
        f"landmarks run `n_steps = {STEPS_PER_LANDMARK}·n` (10,000 → 100,000 steps, 97 % of one pass: the issue's target world). "
        f"The comparison world for ratio 2 (\"trunc. @{settings['compare_landmarks']}\") is the largest world cut after the first "
        f"step at which {settings['compare_landmarks']} distinct landmarks have been seen.",
        "",
        table,
        "",
        "## Headline ratios",
        "",
        *headline_lines(h),
        "## Notes",
        "",
        *[f"- {n}" for n in notes],
        "- *median / worst step*: wall time of `process` calls (`Result.step_times`); a submap's worst step is one that "
        "closes a submap and fuses it (matching + graph update), dc's one that closes a local map and joins the maps of a "
        "level of the tree. *total*: `Result.total_time` (steps + `finalize`, which "
        "for submap SLAM closes the last submap, runs batch LM, the GTSAM marginals and the per-submap path smoothing).",
        "- *peak RSS*: resident high-water mark (`VmHWM`, `submap_slam.bench.peak_rss_mb`) of the run's own "
        "subprocess, which simulated the world and ran "
        "one method: it includes the interpreter, numpy/scipy/gtsam and the dataset (`rss_before_run_mb` in the JSON).",
        "- *ATE*: `evaluation.evaluate(result, dataset)[\"ate\"]`, position RMSE after SE(2) alignment. *landmarks in map*: "
        "`len(result.landmarks)`.",
        f"- A run killed at its time limit reports the statistics of what it completed (from its progress file, step times "
        f"measured by a wrapper around `process`); its total is '> limit'. EKF budget: {settings['ekf_budget']:.0f} s "
        f"(EKF runs are killed at {settings['ekf_kill']:.0f} s); submap time limit: {settings['timeout']:.0f} s.",
        "- *late median step*: over the last 10 % of the steps (for the EKF, when its map is (nearly) complete). "
        "*median step CPU*: thread CPU time of each `process` call (excludes time the process was descheduled). "
        "*CPU/wall*: CPU time of the run over its wall time (< 1: other processes competed for the 2 cores).",
        "- *closure, first / last 10 %*: median wall time of closing a submap (local map extraction, matching, graph "
        "update; for dc, closing the local map and the joins it triggers) over the first and last 10 % of the closures "
        "made while stepping; *graph update*: the iSAM2 update "
        "(plus `calculateEstimate`) inside it. Their growth is the part of submap SLAM's work that grows with the map.",
        "",
        "### Details",
        "",
        detail,
        "",
        "## Machine",
        "",
        cpus_line(info),
        f"- library: `submap_slam` from {info['library']['source']}, "
        f"commit {info['library'].get('commit') or 'unknown'}"
        f"{' (with uncommitted changes)' if info['library'].get('dirty') else ''}, sources sha256 {info['library']['sha256']}",
        f"- {versions_text(info)}, gtsam {info.get('gtsam')}, "
        f"BLAS: {'; '.join(info['blas']) or 'unknown'}; BLAS threads during each run: {info['blas_threads_during_run']}",
        f"- load average (1, 5, 15 min) {load_text(info)} — other processes may share the cores: compare ratios.",
        f"- total wall time of the benchmark: {total_wall:.0f} s ({total_wall / 60:.1f} min)",
        "",
    ]
    path.write_text("\n".join(lines))


def plot(path: Path, rows: list[dict[str, Any]], settings) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    styles = {"ekf": ("C3", "o"), "submap/pose_graph": ("C0", "s"), "submap/joint": ("C2", "D"),
              "submap/joint, solve every 10": ("C1", "^"), "dc": ("C4", "v")}
    fig, (ax_step, ax_total, ax_ate) = plt.subplots(1, 3, figsize=(19, 7.5))
    main = [r for r in rows if not r.get("truncate_landmarks")]
    comp = [r for r in rows if r.get("truncate_landmarks")]
    timeout = settings["timeout"]
    for label, _, _ in METHODS:
        color, marker = styles[label]
        mine = [r for r in main if r["method"] == label]
        timed = [r for r in mine if r.get("step_median_ms") is not None]
        if timed:
            x = [r["n"] if r.get("world_landmarks") is None else r["world_landmarks"] for r in timed]
            ax_step.plot(x, [r["step_median_ms"] for r in timed], marker=marker, color=color, lw=1.8, ms=7,
                         label=f"{label}: median")
            ax_step.plot(x, [r["step_max_ms"] for r in timed], marker=marker, color=color, lw=1, ls=":", mfc="none",
                         ms=6, label=f"{label}: worst")
            partial = [(xi, r["step_median_ms"]) for xi, r in zip(x, timed) if r.get("status") != "ok"]
            if partial:
                ax_step.plot(*zip(*partial), marker="o", ms=16, mfc="none", mec=color, ls="none", mew=1.5,
                             label=f"{label}: run stopped part-way (its completed steps)")
        done = [r for r in mine if r.get("status") == "ok"]
        if done:
            ax_total.plot([r["world_landmarks"] for r in done], [r["total_time_s"] for r in done], marker=marker,
                          color=color, lw=1.8, ms=7, label=label)
            ax_ate.plot([r["world_landmarks"] for r in done], [r["ate_m"] for r in done], marker=marker, color=color,
                        lw=1.8, ms=7, label=label)
        killed = [r for r in mine if str(r.get("status", "")).startswith("killed")]
        if killed:
            limit = settings["ekf_kill"] if label == "ekf" else timeout
            ax_total.plot([r.get("world_landmarks") or r["n"] for r in killed], [limit] * len(killed), marker="^",
                          color=color, ls="none", ms=11, label=f"{label}: killed at {limit:.0f} s (total larger)")
        failed = [r for r in mine if str(r.get("status", "")).startswith("failed") and r.get("child_wall_s")]
        for r in failed:
            ax_total.plot([r.get("world_landmarks") or r["n"]], [r["child_wall_s"]], marker="X", color=color, ls="none",
                          ms=12, mec="k", label=f"{label}: crashed after {r['child_wall_s']:.0f} s"
                                                + (f" (step {r['steps_done']:,} of {r['steps_total']:,})" if r.get("steps_done") else ""))
        for r in comp:
            if r["method"] == label and r.get("step_median_ms") is not None:
                value = r["late_median_ms"] if label == "ekf" else r["step_median_ms"]
                ax_step.plot([r["landmarks"]], [value], marker="*", color=color, ms=16, ls="none", mec="k",
                             label=f"{label}: {r['n']}-lm world cut at {r['truncate_landmarks']} seen"
                                   + (" (last 10 %)" if label == "ekf" else ""))
    ax_step.set(xscale="log", yscale="log", xlabel="landmarks (in the world; ★: in the EKF map)",
                ylabel="time per step [ms]", title="Per-step wall time vs map size")
    ax_total.axhline(TARGETS["target_total_s"], color="grey", ls="--", lw=1)
    from matplotlib.transforms import blended_transform_factory

    ax_total.text(0.02, TARGETS["target_total_s"] * 1.1, f"target for the 10k / 100k world: {TARGETS['target_total_s']:.0f} s",
                  color="grey", fontsize=9, transform=blended_transform_factory(ax_total.transAxes, ax_total.transData))
    ax_total.set(xscale="log", yscale="log", xlabel="landmarks in the world", ylabel="total time [s] (steps + finalize)",
                 title="Total run time vs map size")
    ax_ate.set(xscale="log", xlabel="landmarks in the world", ylabel="ATE [m] (SE(2)-aligned RMSE, log scale)",
               title="Accuracy vs map size")
    ax_ate.set_yscale("log")
    from matplotlib.ticker import FixedLocator, NullFormatter, NullLocator

    xs = sorted({r["world_landmarks"] for r in main if r.get("world_landmarks")})
    for ax in (ax_step, ax_total, ax_ate):
        if xs:
            ax.xaxis.set_major_locator(FixedLocator(xs))
            ax.xaxis.set_major_formatter(matplotlib.ticker.FuncFormatter(lambda v, _: f"{v / 1000:.1f}k" if v >= 1000 else f"{v:.0f}"))
            ax.xaxis.set_minor_locator(NullLocator())
            ax.xaxis.set_minor_formatter(NullFormatter())
    for ax in (ax_step, ax_total, ax_ate):
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=8.5, loc="upper center", bbox_to_anchor=(0.5, -0.13), ncol=2 if ax is ax_step else 1,
                  frameon=False)
    fig.suptitle("Submap SLAM and D&C SLAM vs plain EKF-SLAM on procedural worlds (known association; one subprocess per run)", fontsize=12)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    parser = benchmark_parser(__doc__, __file__, "two small sizes, a smaller comparison world")
    parser.add_argument("--ekf-budget", type=float, default=300.0, metavar="SECONDS",
                        help="no EKF run at sizes past the first whose run exceeds it, nor where the prediction does; "
                             f"an EKF run is killed at 3× the budget {default_text(300)}")
    parser.add_argument("--timeout", type=float, default=TARGETS["target_total_s"], metavar="SECONDS",
                        help=f"a submap run is killed after this, the issue's target {default_text(600)}")
    parser.add_argument("--sizes", type=int, nargs="+", metavar="N",
                        help=f"world landmark targets {default_text(SIZES, QUICK_SIZES)}")
    parser.add_argument("--compare-landmarks", type=int, metavar="N",
                        help=f"map size of ratio 2 {default_text(COMPARE_LANDMARKS, QUICK_COMPARE_LANDMARKS)}")
    parser.add_argument("--seed", type=int, default=0, help=f"simulation seed {default_text(0)}")
    parser.add_argument("--render", type=Path, metavar="JSON",
                        help="write the outputs again from a scaling.json of an earlier run (no run)")
    add_child_options(parser)
    args = parser.parse_args(argv)
    if serve_child(args, measure):  # one run, inside the fresh subprocess
        return 0

    if args.render is not None:
        rerender(args.render, args.out)
        return 0

    sizes = sorted(args.sizes or (QUICK_SIZES if args.quick else SIZES))
    compare_n = args.compare_landmarks or (QUICK_COMPARE_LANDMARKS if args.quick else COMPARE_LANDMARKS)
    ekf_kill = 3 * args.ekf_budget
    t_start = time.perf_counter()
    info = machine_info(gtsam=True)
    info["library"] = library_fingerprint()
    print(f"scaling: sizes {sizes}, steps: one pass (≥ {LONG_WORLD} landmarks: {STEPS_PER_LANDMARK}·n), "
          f"comparison at {compare_n} landmarks, EKF budget {args.ekf_budget:.0f} s, submap time limit {args.timeout:.0f} s, "
          f"{info['cpu_count']} CPUs, load {fmt_load(info['load_average_start'])}", flush=True)
    rows: list[dict[str, Any]] = []
    notes: list[str] = []

    def report(row):
        rows.append(_finish(row, ekf_kill if row["method"] == "ekf" else args.timeout))
        if row.get("status") == "ok":
            print(f"  {row['method']:18s} n={row['world_label']:>14s}: {row['landmarks']:5d} lm, {row['steps']:6d} steps, "
                  f"median {row['step_median_ms']:8.3f} ms, worst {row['step_max_ms']:8.1f} ms, total {row['total_time_s']:7.1f} s "
                  f"(finalize {row['finalize_s']:.1f}), RSS {row['peak_rss_mb']:.0f} MB, ATE {row['ate_m']:.3f} m "
                  f"[{time.perf_counter() - t_start:.0f} s]", flush=True)
        else:
            print(f"  {row['method']:18s} n={row['world_label']:>14s}: {row['status']} [{time.perf_counter() - t_start:.0f} s]", flush=True)

    stopped: dict[str, str] = {}
    capped: set[str] = set()
    for n in sizes:
        for label, _, _ in METHODS:
            spec = {"method": label, "n": n, "n_steps": steps_for(n), "seed": args.seed, "truncate_landmarks": None,
                    "world": WORLD}
            previous = [r for r in rows if r["method"] == label and not r.get("truncate_landmarks")]
            is_ekf = label == "ekf"
            if label in stopped and (is_ekf or n != max(sizes)):
                report({**spec, "status": f"skipped: {stopped[label]}"})
                continue
            if n > MAX_LANDMARKS.get(label, n):
                if label not in capped:
                    capped.add(label)
                    notes.append(f"`{label}` not run above {MAX_LANDMARKS[label]} landmarks (`MAX_LANDMARKS`: "
                                 f"its dense covariance of the whole map fits neither the memory nor the time limit).")
                report({**spec, "status": f"skipped: above its cap of {MAX_LANDMARKS[label]} landmarks"})
                continue
            predicted = _predict(previous, n, steps_for(n), is_ekf)
            limit = args.ekf_budget if is_ekf else args.timeout
            if predicted is not None and predicted > limit and (is_ekf or n != max(sizes)):
                why = f"predicted {predicted:.0f} s > {'budget' if is_ekf else 'time limit'} {limit:.0f} s"
                stopped[label] = f"larger than n={n}, {why}"
                notes.append(f"`{label}` not run at n ≥ {n}: {why} (from the n={previous[-1]['n']} run"
                             + (", scaled by landmarks² × steps)" if is_ekf else ", growth exponent of the last two sizes)"))
                report({**spec, "status": f"skipped: {why}"})
                continue
            row = run_method(spec, ekf_kill if is_ekf else args.timeout)
            report(row)
            if is_ekf and (row.get("status") != "ok" or row["total_time_s"] > args.ekf_budget):
                stopped[label] = f"the n={n} run exceeded the budget"
                notes.append(f"`ekf` stopped after n={n}: its run took {row.get('total_label') or row['status']} s "
                             f"> budget {args.ekf_budget:.0f} s.")
            elif not is_ekf and row.get("status") != "ok":
                stopped[label] = f"the n={n} run was {row['status']}"
                notes.append(f"`{label}` at n={n}: {row['status'].rstrip('.')}"
                             + ("; larger sizes skipped except the target world." if n != max(sizes) else "."))

    # Ratio 2: the largest world cut where ~compare_n landmarks have been seen, every method.
    big = max((n for n in sizes if n > compare_n), default=None)
    if big is not None:
        for label, _, _ in METHODS:
            spec = {"method": label, "n": big, "n_steps": steps_for(big), "seed": args.seed, "truncate_landmarks": compare_n,
                    "world": WORLD}
            report(run_method(spec, ekf_kill if label == "ekf" else args.timeout))
        at = next((r for r in rows if r["method"] == "ekf" and r["n"] == compare_n and not r.get("truncate_landmarks")), None)
        cut = next((r for r in rows if r.get("truncate_landmarks") and r.get("steps")), {})
        why = (f"the EKF did not run the {compare_n}-landmark world ({at['status']})" if at is not None and at.get("status") != "ok"
               else f"a world on which every method sees the same steps while the EKF's map grows to ~{compare_n} landmarks")
        notes.append(f"Ratio 2: {why}. Every method also ran the {big}-landmark world cut after the first step at which "
                     f"{compare_n} distinct landmarks had been seen ({cut.get('steps', '?')} steps); the EKF's per-step time is "
                     f"its median over the last 10 % of those steps (its map then holds ~{int(0.9 * compare_n)}-{compare_n} "
                     f"landmarks), the submap methods' their median over the whole cut run (their per-step work is bounded by "
                     f"the submap size, not the map's).")
    else:
        notes.append(f"Ratio 2 not measured: no world larger than {compare_n} landmarks among the sizes.")

    notes.extend(exponent_notes(rows))
    hashes = {r["library"]["sha256"] for r in rows if isinstance(r.get("library"), dict)}
    if len(hashes - {info["library"]["sha256"]}) or len(hashes) > 1:
        notes.append(f"WARNING: the library changed while the benchmark ran — the rows used {len(hashes)} different "
                     f"versions of `submap_slam` (sha256 prefixes {sorted(hashes)}; at start {info['library']['sha256']}).")
    info["load_average_end"] = load_average()
    settings = {"quick": args.quick, "sizes": sizes, "steps_rule": f"one pass (n_steps=None); n ≥ {LONG_WORLD}: {STEPS_PER_LANDMARK}·n",
                "compare_landmarks": compare_n, "seed": args.seed, "ekf_budget": args.ekf_budget, "ekf_kill": ekf_kill,
                "timeout": args.timeout, "world": WORLD, "methods": {m[0]: {"method": m[1], "config": m[2]} for m in METHODS},
                "late_fraction": LATE_FRACTION, "targets": TARGETS}
    render(rows, notes, info, settings, time.perf_counter() - t_start, args.out)
    return 0


def render(rows, notes, info, settings, total_wall: float, out: Path) -> None:
    """Print the tables and ratios; write ``scaling.md``, ``scaling.json`` and ``scaling.png`` to ``out``."""
    from submap_slam.reporting.tables import markdown_table

    h = headline(rows, settings["sizes"], settings["compare_landmarks"], settings["timeout"])
    table = markdown_table(rows, COLUMNS)
    detail = markdown_table(rows, DETAIL_COLUMNS)
    print()
    print(table)
    print()
    print(detail)
    print()
    print("\n".join(headline_lines(h)))
    for note in notes:
        print(f"- {note}")
    print(f"total wall time: {total_wall:.0f} s")

    out.mkdir(parents=True, exist_ok=True)
    write_markdown(out / "scaling.md", table, detail, h, info, settings, notes, total_wall)
    report_json = {"settings": settings, "machine": info, "headline": h, "notes": notes, "total_wall_s": total_wall, "rows": rows}
    write_json(out / "scaling.json", report_json, indent=2)
    plot(out / "scaling.png", rows, settings)
    print(f"wrote {out / 'scaling.md'}, {out / 'scaling.json'}, {out / 'scaling.png'}")


def rerender(path: Path, out: Path) -> None:
    """Outputs again from a ``scaling.json`` (no run): failure messages re-read from the stored stderr."""
    report = json.loads(path.read_text())
    rows, notes = report["rows"], report["notes"]
    for row in rows:
        if "stderr_tail" in row:
            old = row.get("status", "")
            row.setdefault("steps", row.get("steps_done"))
            _failure_status(row)
            _short_status(row)
            notes = [n.replace(old, row["status"]) for n in notes]
            if row["n"] == max(report["settings"]["sizes"]):
                notes = [n.replace("; larger sizes skipped except the target world.", ".").replace("..", ".") for n in notes]
    render(rows, notes, report["machine"], report["settings"], report["total_wall_s"], out)


if __name__ == "__main__":
    sys.exit(main())
