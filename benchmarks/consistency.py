#!/usr/bin/env python
"""Monte Carlo consistency of plain EKF-SLAM, submap SLAM, D&C SLAM and FastSLAM: robot ANEES over time, landmark ANEES.

For every world of ``WORLDS`` and every seed ``0 … runs − 1`` the script simulates the world
(``load_dataset(spec, seed, options)``) and runs every method of ``METHODS`` with known data
association (consistency is a property of the estimator, not of the matcher):

- ``ekf``: ``runner.run("ekf", dataset, {"association": {"mode": "known"}})``;
- ``submap``: ``runner.run("submap", dataset, SUBMAP)``, joint fusion (submap joining), a submap
  closed every 40 m travelled (the default bound of 30 landmarks would close one at every scan
  on the toolbox world, where the whole map of 30 landmarks is in view);
- ``dc``: ``runner.run("dc", dataset, …)``, Divide and Conquer SLAM over the same local maps
  (the same closing), joined by the EKF map-joining equations in a binary tree;
- ``fastslam2`` and ``fastslam1``: ``runner.run("fastslam2", dataset, FASTSLAM)``, 100 particles
  (the toolbox's), the weighted mean path (``estimate="mean"``), whose covariance is the particle
  spread: not a calibrated covariance (``Estimator.calibrated_covariance`` is False), shown for
  what it is — Bailey et al. (2006) found FastSLAM's turns optimistic on long runs.

Worlds:

- **toolbox** (``sim:toolbox``): the classic OpenSLAM EKF-SLAM toolbox scenario, one loop of
  its built-in world (31 landmarks, 3962 steps, observations every 8th step);
- **large loop** (``sim:corridor`` with ``LARGE_LOOP``): a 200 m × 40 m rectangular road driven
  twice (2500 steps of 0.2 s, 160 landmarks along the two long sides, a scan every other step);
  the 40 m short sides have no landmarks, so every lap comes back to known landmarks with a
  heading error — the case where EKF linearisation errors show.

Per run and method: the robot NEES at every pose, ``evaluation.metrics.pose_nees(result.poses,
result.pose_covs, truth.poses)`` — each method's reported trajectory: the EKF's filtered pose
after each step, the submap method's final (smoothed) path — and the NEES of every landmark of
the final map against its true position (world frame, no alignment; ``evaluation.metrics.nees``).

Reported: the per-step ANEES over the runs (``evaluation.metrics.anees``) against the two-sided 95 %
χ² band of ``evaluation.metrics.anees_bounds(runs, 3)`` (χ²₃, mean 3; undefined where the covariance
is singular: pose 0, and the EKF's pose 1); its mean over the steps, the fraction of steps inside
the band, and — the ANEES being a mean, dominated by the worst runs — the per-step median NEES
over the runs, averaged over the steps (χ²₃ median 2.37: the typical run); the landmark ANEES
over runs and landmarks, and per landmark against ``anees_bounds(runs, 2)`` (the fraction of
landmarks inside). The robot ANEES over time: its mean over each quarter of the poses. A run that
fails is reported with its error and left out.

``--methods`` runs only some methods and keeps the other methods' rows (summary, series and runs)
from the ``consistency.json`` already in ``--out``, when that file has the same worlds, number of
runs and configuration of the kept method; the report says which rows were kept and from which
commit.

Run from the repository root::

    python benchmarks/consistency.py                # 50 runs, 3-5 minutes on 2 cores
    python benchmarks/consistency.py --quick        # 5 runs, < 1 minute (writes to --out too)
    python benchmarks/consistency.py --runs 100 --out /tmp/c
    python benchmarks/consistency.py --methods fastslam1 fastslam2   # those rows again, the others kept

Outputs (``--out``, default ``benchmarks/results``): ``consistency.md``, ``consistency.json``
(settings, machine, summary, the ANEES series, every run), ``consistency.png``.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
import traceback
import warnings
from pathlib import Path
from typing import Any

from submap_slam.bench import (benchmark_parser, cpus_line, default_text, load_average, load_text, machine_info,
                               pool_map, versions_text, write_json)

RUNS, QUICK_RUNS = 50, 5
POSE_DOF, LANDMARK_DOF = 3, 2
CONFIDENCE = 0.95
LARGE_LOOP: dict[str, Any] = {"length": 200.0, "width": 40.0, "landmark_density": 0.05, "dt": 0.2, "observe_every": 2}
WORLDS: dict[str, tuple[str, dict[str, Any]]] = {  # label → (dataset spec, options)
    "toolbox": ("sim:toolbox", {}),
    "large loop": ("sim:corridor", LARGE_LOOP),
}
SUBMAP: dict[str, Any] = {
    "local": {"association": {"mode": "known"}},
    "fusion": "joint",
    "closing": {"max_landmarks": None, "max_distance": 40.0},
}
FASTSLAM: dict[str, Any] = {"association": {"mode": "known"}, "particles": 100, "estimate": "mean"}
METHODS: dict[str, tuple[str, dict[str, Any]]] = {  # label → (registry name, configuration)
    "ekf": ("ekf", {"association": {"mode": "known"}}),
    "submap": ("submap", SUBMAP),
    "dc": ("dc", {"local": SUBMAP["local"], "closing": SUBMAP["closing"]}),
    "fastslam2": ("fastslam2", FASTSLAM),
    "fastslam1": ("fastslam1", FASTSLAM),
}

COLUMNS = [
    ("world", "world", ""),
    ("method", "method", ""),
    ("runs", "runs", "d"),
    ("failed", "failed", "d"),
    ("robot_anees", "robot ANEES (mean over steps)", ".4g"),
    ("robot_inside", "steps inside band", ".3f"),
    ("robot_anees_last", "robot ANEES, last 10 % of steps", ".4g"),
    ("robot_quarters_label", "robot ANEES by quarter of the run", ""),
    ("robot_median", "median NEES over runs (mean over steps)", ".4g"),
    ("band_label", "95 % band (χ²₃)", ""),
    ("landmark_anees", "landmark ANEES", ".4g"),
    ("landmark_inside", "landmarks inside band", ".3f"),
    ("landmark_band_label", "95 % band (χ²₂)", ""),
    ("ate", "mean ATE [m]", ".3f"),
    ("time", "mean time per run [s]", ".2f"),
    ("source", "run", ""),
]
LAST_FRACTION = 0.1
QUARTERS = 4


# --------------------------------------------------------------------------- one run (worker)


def run_one(world: str, spec: str, options: dict[str, Any], method: str, name: str, config: dict[str, Any],
            seed: int) -> dict[str, Any]:
    """One method on one seeded world: the robot NEES per pose and the NEES per true landmark id.

    Never raises: an exception becomes the row's ``error`` (with its traceback)."""
    import numpy as np

    from submap_slam.datasets import load_dataset
    from submap_slam.evaluation import evaluate, metrics
    from submap_slam.runner import run
    from submap_slam.stream import UNKNOWN_ID

    row: dict[str, Any] = {"world": world, "method": method, "seed": seed, "error": None}
    try:
        dataset = load_dataset(spec, seed, options)
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            result = run(name, dataset, config)
        truth = dataset.truth
        row["pose_nees"] = metrics.pose_nees(result.poses, result.pose_covs, truth.poses).tolist()
        known = result.landmark_truth_ids != UNKNOWN_ID
        ids, first = np.unique(result.landmark_truth_ids[known], return_index=True)
        rows_of = {int(i): r for r, i in enumerate(truth.landmark_ids.tolist())}
        sel = np.flatnonzero(known)[first]
        true_rows = np.array([rows_of.get(int(i), -1) for i in ids.tolist()], dtype=int)
        keep = true_rows >= 0
        errors = result.landmarks.xy[sel[keep]] - truth.landmarks[true_rows[keep]]
        row["landmark_ids"] = ids[keep].tolist()
        row["landmark_nees"] = metrics.nees(errors, result.landmarks.cov[sel[keep]]).tolist()
        scores = evaluate(result, dataset)
        row.update(ate=scores["ate"], time=result.total_time, steps=len(result.step_times),
                   warnings=sorted({str(w.message) for w in caught}))
    except Exception as exc:  # a failed run is a result of the Monte Carlo, not its end
        row.update(error=f"{type(exc).__name__}: {exc}", traceback=traceback.format_exc())
    return row


def _run_job(job: tuple) -> dict[str, Any]:
    return run_one(*job)


def _failed_job(job: tuple, exc: BaseException) -> dict[str, Any]:
    """The row of a run whose worker died (a crash, out of memory)."""
    world, _, _, method, _, _, seed = job
    return {"world": world, "method": method, "seed": seed, "error": f"worker failed: {type(exc).__name__}: {exc}"}


def monte_carlo(worlds: dict[str, tuple[str, dict[str, Any]]], methods: dict[str, tuple[str, dict[str, Any]]],
                runs: int, workers: int = 2, progress: bool = True) -> list[dict[str, Any]]:
    """Every (world, method, seed ``0 … runs − 1``) run, on a process pool of ``workers``
    (``1``: in this process); rows ordered by world, method, seed. A run whose worker dies
    gets an error row; the others go on."""
    from tqdm import tqdm

    if runs < 1 or workers < 1:
        raise ValueError(f"runs and workers must be at least 1, got {runs} and {workers}")
    jobs = [(world, spec, options, method, name, config, seed)
            for world, (spec, options) in worlds.items() for method, (name, config) in methods.items()
            for seed in range(runs)]
    bar = tqdm(total=len(jobs), desc="consistency", unit="run", disable=not progress)
    rows = []
    with bar:
        if workers == 1:
            for job in jobs:
                rows.append(_run_job(job))
                bar.update()
        else:
            for _, row in pool_map(_run_job, jobs, workers, _failed_job):
                rows.append(row)
                if row["error"]:
                    bar.write(f"failed: {row['world']} · {row['method']} · seed {row['seed']}: {row['error']}",
                              file=sys.stderr)
                bar.update()
    order = {(w, m, s): i for i, (w, _, _, m, _, _, s) in enumerate(jobs)}
    return sorted(rows, key=lambda r: order[r["world"], r["method"], r["seed"]])


# --------------------------------------------------------------------------- statistics


def _bounds(counts, dof: int):
    """Per entry, the 95 % ANEES band of ``counts`` runs (NaN where there is no run)."""
    import numpy as np

    from submap_slam.evaluation import metrics

    lo, hi = np.full(len(counts), np.nan), np.full(len(counts), np.nan)
    for n in np.unique(counts[counts > 0]):
        lo[counts == n], hi[counts == n] = metrics.anees_bounds(int(n), dof, CONFIDENCE)
    return lo, hi


def _rounded(values) -> list[float]:
    """``values`` to 5 significant digits (the series of the JSON file; the summary is exact)."""
    return [float(f"{v:.5g}") for v in values.tolist()]


def _median_over_runs(nees):
    """Per step, the median NEES over the runs where it is defined (NaN where none is)."""
    import numpy as np

    out = np.full(nees.shape[1], np.nan)
    defined = np.isfinite(nees).any(axis=0)
    out[defined] = np.nanmedian(nees[:, defined], axis=0)
    return out


def _quarters(robot) -> dict[str, Any]:
    """The robot ANEES series ``(poses,)`` averaged over each of ``QUARTERS`` equal spans of the poses
    (where it is defined): ``robot_quarters`` and its label."""
    import numpy as np

    means = [float(np.nanmean(part)) if np.isfinite(part).any() else float("nan")
             for part in np.array_split(np.asarray(robot, dtype=float), QUARTERS)]
    return {"robot_quarters": means, "robot_quarters_label": " / ".join(f"{m:.3g}" for m in means)}


def analyse(rows: list[dict[str, Any]], worlds: list[str], methods: list[str]) -> tuple[list[dict], dict]:
    """The summary table (one row per world and method) and the series behind the plot.

    Robot: the runs' NEES stacked over the common number of poses (``evaluation.metrics.anees``; the
    band at each step from the number of runs whose NEES is defined there). Landmarks: a matrix of
    runs × true ids (NaN where a run has no estimate), its ANEES per landmark and its mean over
    every defined entry.
    """
    import numpy as np

    from submap_slam.evaluation import metrics

    summary, series = [], {}
    for world in worlds:
        for method in methods:
            ok = [r for r in rows if r["world"] == world and r["method"] == method and not r["error"]]
            failed = sum(1 for r in rows if r["world"] == world and r["method"] == method and r["error"])
            out: dict[str, Any] = {"world": world, "method": method, "runs": len(ok), "failed": failed}
            if not ok:
                summary.append(out)
                continue
            poses = min(len(r["pose_nees"]) for r in ok)
            nees = np.array([r["pose_nees"][:poses] for r in ok], dtype=float)
            robot = metrics.anees(nees)
            median = _median_over_runs(nees)
            lo, hi = _bounds(np.isfinite(nees).sum(axis=0), POSE_DOF)
            defined = np.isfinite(robot)
            last = np.arange(poses) >= poses - max(1, int(LAST_FRACTION * poses))
            ids = sorted({i for r in ok for i in r["landmark_ids"]})
            column = {i: c for c, i in enumerate(ids)}
            lm = np.full((len(ok), len(ids)), np.nan)
            for k, r in enumerate(ok):
                lm[k, [column[i] for i in r["landmark_ids"]]] = r["landmark_nees"]
            per_landmark = metrics.anees(lm) if ids else np.zeros(0)
            lm_lo, lm_hi = _bounds(np.isfinite(lm).sum(axis=0), LANDMARK_DOF)
            lm_defined = np.isfinite(per_landmark)
            band, lm_band = metrics.anees_bounds(len(ok), POSE_DOF, CONFIDENCE), metrics.anees_bounds(
                len(ok), LANDMARK_DOF, CONFIDENCE)
            out.update(
                poses=poses,
                robot_anees=float(np.mean(robot[defined])),
                robot_inside=float(np.mean((robot[defined] >= lo[defined]) & (robot[defined] <= hi[defined]))),
                robot_anees_last=float(np.mean(robot[defined & last])),
                **_quarters(robot),
                robot_median=float(np.mean(median[defined])),
                band=list(band), band_label=f"[{band[0]:.2f}, {band[1]:.2f}]",
                landmark_anees=float(np.nanmean(lm)) if np.isfinite(lm).any() else float("nan"),
                landmark_inside=float(np.mean((per_landmark[lm_defined] >= lm_lo[lm_defined])
                                              & (per_landmark[lm_defined] <= lm_hi[lm_defined])))
                if lm_defined.any() else float("nan"),
                landmark_band=list(lm_band), landmark_band_label=f"[{lm_band[0]:.2f}, {lm_band[1]:.2f}]",
                ate=float(np.mean([r["ate"] for r in ok])),
                time=float(np.mean([r["time"] for r in ok])),
            )
            summary.append(out)
            series.setdefault(world, {})[method] = {
                "robot_anees": _rounded(robot), "robot_median": _rounded(median),
                "robot_runs": np.isfinite(nees).sum(axis=0).tolist(),
                "landmark_ids": ids, "landmark_anees": _rounded(per_landmark),
                "landmark_runs": np.isfinite(lm).sum(axis=0).tolist(),
            }
    return summary, series


# --------------------------------------------------------------------------- kept rows


def _git(*args: str, where: Path | None = None) -> str | None:
    """A read-only git query in the checkout holding ``where`` (default: this script; ``None``
    outside a checkout)."""
    try:
        return subprocess.run(["git", "-C", str(where or Path(__file__).resolve().parent), *args], capture_output=True,
                              text=True, check=True).stdout.strip() or None
    except (OSError, subprocess.CalledProcessError):
        return None


def library_commit() -> str | None:
    """The repository's commit, with ``+`` when ``submap_slam/`` has uncommitted changes
    (``SUBMAP_SLAM_COMMIT`` names the commit of an exported snapshot, as in ``benchmarks/scaling.py``)."""
    if os.environ.get("SUBMAP_SLAM_COMMIT"):
        return os.environ["SUBMAP_SLAM_COMMIT"]
    commit = _git("rev-parse", "--short", "HEAD")
    dirty = _git("status", "--porcelain", "--", str(Path(__file__).resolve().parents[1] / "submap_slam"))
    return commit and commit + ("+" if dirty else "")


def _plain(value: Any) -> Any:
    """``value`` as it reads back from JSON (tuples as lists)."""
    return json.loads(json.dumps(value))


def load_kept(path: Path, worlds: dict[str, tuple[str, dict[str, Any]]],
              methods: dict[str, tuple[str, dict[str, Any]]], runs: int) -> dict[str, Any]:
    """The rows of ``methods`` from an earlier ``consistency.json``: its summary rows, series and
    runs, and where they come from (``commit``: the file's own record, else the commit that last
    changed the file). Raises ``ValueError`` naming the file and the field when the earlier run
    does not match this one (worlds, number of runs, a method's configuration or rows)."""
    if not path.is_file():
        raise ValueError(f"{path}: no earlier results to keep the rows of {', '.join(methods)} from")
    try:
        old = json.loads(path.read_text())
        settings = old["settings"]
    except (json.JSONDecodeError, KeyError, TypeError) as exc:
        raise ValueError(f"{path}: not a consistency.json ({type(exc).__name__}: {exc})") from None
    if settings.get("runs") != runs:
        raise ValueError(f"{path}: settings.runs is {settings.get('runs')}, this run has {runs}")
    if settings.get("worlds") != _plain(worlds):
        raise ValueError(f"{path}: settings.worlds differ from WORLDS")
    for method, spec in methods.items():
        if settings.get("methods", {}).get(method) != _plain(spec):
            raise ValueError(f"{path}: settings.methods.{method} is {settings.get('methods', {}).get(method)}, "
                             f"METHODS has {_plain(spec)}")
    commit = old.get("machine", {}).get("commit") or (
        f"{c} (the commit that last wrote the file)" if (c := _git("log", "-1", "--format=%h", "--", path.name, where=path.resolve().parent)) else "unknown")
    summary = [r for r in old["summary"] if r["method"] in methods]
    missing = [(w, m) for w in worlds for m in methods if not any(r["world"] == w and r["method"] == m for r in summary)]
    if missing:
        raise ValueError(f"{path}: summary has no row for {missing}")
    for r in summary:
        if "robot_quarters" not in r and r.get("runs"):
            r.update(_quarters(old["series"][r["world"]][r["method"]]["robot_anees"]))
        r["commit"] = r.get("commit") or commit
        r["source"] = f"kept: {r['commit'].split()[0]}"
    return {"methods": list(methods), "commit": commit, "wall_s": old.get("wall_s"), "machine": old.get("machine"),
            "summary": summary,
            "series": {w: {m: v for m, v in per.items() if m in methods} for w, per in old.get("series", {}).items()},
            "runs": [r for r in old.get("runs", []) if r["method"] in methods]}


# --------------------------------------------------------------------------- outputs


def write_markdown(path: Path, summary: list[dict[str, Any]], settings: dict[str, Any], info: dict[str, Any],
                   wall: float) -> str:
    """Write the markdown report; returns its table."""
    from submap_slam.reporting.tables import markdown_table

    table = markdown_table(summary, COLUMNS)
    worlds = "; ".join(f"**{w}**: `{spec}` {opts or ''}" for w, (spec, opts) in settings["worlds"].items())
    failures = [f"- {r['world']} · {r['method']} · seed {r['seed']}: {r['error']}" for r in settings["failures"]]
    lines = [
        "# Consistency: robot and landmark ANEES over a Monte Carlo",
        "",
        f"`python benchmarks/consistency.py{' --quick' if settings['quick'] else ''} --runs {settings['runs']}`: "
        f"{settings['runs']} seeded runs per world and method, known data association. Worlds: {worlds}. "
        "Methods: " + "; ".join(f"`{m}`: `{name}` `{config}`" for m, (name, config) in settings["methods"].items()) + ".",
        "",
        table,
        "",
        *([f"- *run*: rows of this run (commit {info.get('commit') or 'unknown'}, wall time below) or kept from the "
           f"earlier run in this file (`--methods`): {', '.join(f'`{m}`' for m in settings['kept']['methods'])} "
           f"from commit {settings['kept']['commit']} (its wall time {settings['kept']['wall_s'] or 0:.0f} s, "
           f"load {load_text(settings['kept']['machine'] or {})})."] if settings.get("kept") else []),
        "- *robot ANEES*: at each pose, the robot NEES (χ²₃) averaged over the runs (`evaluation.metrics.anees`); its mean over the "
        "poses where it is defined (not where the covariance is singular: pose 0, and the EKF's pose 1), the fraction "
        "of poses where it lies inside the two-sided 95 % band `evaluation.metrics.anees_bounds(runs, 3)`, and its mean over the "
        "last 10 % of the poses; *by quarter*: its mean over each quarter of the poses (its drift over the run). "
        "Each method's reported trajectory: the EKF's filtered pose after each step, the submap method's final "
        "(smoothed) path, dc's local paths on their joined bases, FastSLAM's weighted mean of the particles with the "
        "particle spread as its covariance (not calibrated: `calibrated_covariance` is False). Consistent: inside the band; above it: overconfident; below: pessimistic. A mean, the "
        "ANEES is dominated by the worst runs: *median NEES over runs* (per pose, then averaged over the poses; "
        "χ²₃ median 2.37) shows the typical run.",
        "- *landmark ANEES*: the NEES (χ²₂) of every landmark of the final map against its true position (world frame, "
        "no alignment), averaged over runs and landmarks; *landmarks inside band*: the fraction of landmarks whose ANEES "
        "over the runs lies in `anees_bounds(runs, 2)`.",
        "- *mean ATE*: position RMSE after SE(2) alignment (`evaluation.evaluate`); *time*: `Result.total_time` (steps and "
        "`finalize`), runs two at a time on the machine below.",
        "",
        "![robot and landmark ANEES](consistency.png)",
        "",
    ]
    if failures:
        lines += ["## Failed runs", "", *failures, ""]
    lines += [
        "## Machine",
        "",
        cpus_line(info),
        f"- {versions_text(info)}; {settings['workers']} worker processes",
        f"- load average (1, 5, 15 min) {load_text(info)}",
        f"- total wall time of the benchmark: {wall:.0f} s",
        "",
    ]
    path.write_text("\n".join(lines))
    return table


def plot(path: Path, summary: list[dict[str, Any]], series: dict[str, Any], worlds: list[str],
         methods: list[str]) -> None:
    """Top row: robot ANEES against the step per world (log y, the 95 % band shaded; dashed: the
    median NEES over the runs, dash-dotted: the median of χ²₃); bottom
    row: ANEES of each landmark over the runs, against its true id, with its band."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np
    from matplotlib.ticker import LogFormatterSciNotation, LogLocator, NullFormatter, ScalarFormatter
    from scipy.stats import chi2

    colors = {m: f"C{i}" for i, m in enumerate(methods)}
    fig, axes = plt.subplots(2, len(worlds), figsize=(7 * len(worlds), 8.5), squeeze=False)
    for col, world in enumerate(worlds):
        ax_robot, ax_lm = axes[0, col], axes[1, col]
        banded = False
        for method in methods:
            s = series.get(world, {}).get(method)
            if s is None:
                continue
            row = next(r for r in summary if r["world"] == world and r["method"] == method)
            robot = np.array(s["robot_anees"], dtype=float)
            steps = np.arange(len(robot))
            if not banded:  # the band depends only on the number of runs: shade it once
                ax_robot.fill_between(steps, *_bounds(np.array(s["robot_runs"]), POSE_DOF), color="0.8",
                                      label=f"95 % band, {row['runs']} runs")
                ax_lm.fill_between(np.arange(len(s["landmark_ids"])),
                                   *_bounds(np.array(s["landmark_runs"]), LANDMARK_DOF),
                                   color="0.8", step="mid", label="95 % band")
                banded = True
            ax_robot.plot(steps, robot, color=colors[method], lw=0.8,
                          label=f"{method} ANEES (mean {row['robot_anees']:.3g}, "
                                f"{100 * row['robot_inside']:.0f} % inside)")
            ax_robot.plot(steps, np.array(s["robot_median"], dtype=float), color=colors[method], lw=0.6, ls="--",
                          alpha=0.8, label=f"{method} median NEES over runs")
            ax_lm.plot(np.arange(len(s["landmark_ids"])), s["landmark_anees"], "o", ms=3, color=colors[method],
                       label=f"{method} (ANEES {row['landmark_anees']:.3g})")
        if not banded:
            for ax in (ax_robot, ax_lm):
                ax.text(0.5, 0.5, "no successful run", transform=ax.transAxes, ha="center")
        ax_robot.axhline(POSE_DOF, color="k", lw=0.6, ls=":")
        ax_robot.axhline(chi2.median(POSE_DOF), color="k", lw=0.6, ls="-.")  # where a consistent median lies
        ax_lm.axhline(LANDMARK_DOF, color="k", lw=0.6, ls=":")
        ax_robot.set(yscale="log", xlabel="step", ylabel="robot ANEES (χ²₃ per run)", title=f"{world}: robot pose")
        ax_lm.set(yscale="log", xlabel="landmark (true id order)", ylabel="landmark ANEES (χ²₂ per run)",
                  title=f"{world}: final map")
        for ax in (ax_robot, ax_lm):
            lo, hi = ax.get_ylim()
            if hi / lo < 1e5:  # plain numbers at 1, 2, 3, 5 per decade
                ax.yaxis.set_major_locator(LogLocator(subs=(1.0, 2.0, 3.0, 5.0)))
                ax.yaxis.set_major_formatter(ScalarFormatter())
            else:  # many decades (FastSLAM's collapsed spread): powers of ten
                ax.yaxis.set_major_locator(LogLocator(numticks=10))
                ax.yaxis.set_major_formatter(LogFormatterSciNotation())
            ax.yaxis.set_minor_formatter(NullFormatter())
            ax.grid(True, which="both", alpha=0.25)
            if banded:
                ax.legend(fontsize=8, loc="upper left")
    fig.suptitle("Consistency over a Monte Carlo: ANEES against its 95 % χ² band (above: overconfident)")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def write_outputs(out: Path, rows: list[dict[str, Any]], worlds: dict[str, tuple[str, dict[str, Any]]],
                  methods: dict[str, tuple[str, dict[str, Any]]], settings: dict[str, Any], info: dict[str, Any],
                  wall: float, kept: dict[str, Any] | None = None) -> tuple[list[dict[str, Any]], str]:
    """Analyse the runs and write ``consistency.md``, ``.json`` and ``.png`` under ``out``, with the
    rows of ``kept`` (:func:`load_kept`) for its methods; returns the summary and the markdown table."""
    kept_methods = kept["methods"] if kept else []
    fresh, series = analyse(rows, list(worlds), [m for m in methods if m not in kept_methods])
    for r in fresh:
        r.update(commit=info.get("commit"), source="this run")
    if kept:
        for world, per in kept["series"].items():
            series.setdefault(world, {}).update(per)
        rows = rows + kept["runs"]
    order = {m: i for i, m in enumerate(methods)}
    summary = sorted(fresh + (kept["summary"] if kept else []),
                     key=lambda r: (list(worlds).index(r["world"]), order[r["method"]]))
    series = {w: {m: series[w][m] for m in methods if m in series.get(w, {})} for w in worlds if w in series}
    settings = {**settings, "worlds": worlds, "methods": methods,
                "kept": {k: v for k, v in kept.items() if k in ("methods", "commit", "wall_s", "machine")} if kept else None,
                "failures": [{k: r[k] for k in ("world", "method", "seed", "error")} for r in rows if r["error"]]}
    out.mkdir(parents=True, exist_ok=True)
    table = write_markdown(out / "consistency.md", summary, settings, info, wall)
    runs = [{k: v for k, v in r.items() if k not in ("pose_nees", "landmark_nees", "landmark_ids")} for r in rows]
    write_json(out / "consistency.json",
               {"settings": settings, "machine": info, "wall_s": wall, "summary": summary, "series": series, "runs": runs})
    plot(out / "consistency.png", summary, series, list(worlds), list(methods))
    return summary, table


def main(argv: list[str] | None = None) -> int:
    parser = benchmark_parser(__doc__, __file__, f"{QUICK_RUNS} runs per world and method")
    parser.add_argument("--runs", type=int, metavar="N",
                        help=f"Monte Carlo runs per world and method {default_text(RUNS, QUICK_RUNS)}")
    parser.add_argument("--workers", type=int, default=2,
                        help=f"worker processes; 1: the runs in this process {default_text(2)}")
    parser.add_argument("--methods", nargs="+", choices=list(METHODS), metavar="METHOD",
                        help="run only these methods and keep the others' rows from the consistency.json in --out "
                             "(same worlds, runs and configurations) (default: every method)")
    args = parser.parse_args(argv)
    runs = args.runs or (QUICK_RUNS if args.quick else RUNS)
    methods = {m: METHODS[m] for m in METHODS if m in (args.methods or METHODS)}
    kept = None
    if len(methods) < len(METHODS):
        try:
            kept = load_kept(args.out / "consistency.json", WORLDS,
                             {m: spec for m, spec in METHODS.items() if m not in methods}, runs)
        except ValueError as exc:
            parser.error(str(exc))

    t0 = time.perf_counter()
    info = machine_info()
    info["commit"] = library_commit()
    print(f"consistency: {runs} runs × worlds {list(WORLDS)} × methods {list(methods)}"
          + (f" (kept: {kept['methods']} from {kept['commit']})" if kept else ""), flush=True)
    rows = monte_carlo(WORLDS, methods, runs, args.workers)
    info["load_average_end"] = load_average()
    wall = time.perf_counter() - t0
    settings = {"quick": args.quick, "runs": runs, "workers": args.workers, "confidence": CONFIDENCE}
    _, table = write_outputs(args.out, rows, WORLDS, METHODS, settings, info, wall, kept)
    print("\n" + table + f"\n\nwrote {args.out}/consistency.md, .json, .png ({wall:.0f} s)", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
