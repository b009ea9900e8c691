#!/usr/bin/env python
"""The headline comparison: plain EKF, submap SLAM (joint and pose graph), iSAM2 and the batch optimum.

Every method runs every dataset with known data association, through the benchmark harness
(:func:`submap_slam.harness.run_sweep`: a process pool of ``--workers`` processes, each row
appended to ``compare.jsonl`` as it finishes, so an interrupted or repeated run resumes and only
computes the cells that are missing). Methods (``VARIANTS``):

- ``ekf/known``: plain EKF-SLAM, ``{"association": {"mode": "known"}}``;
- ``submap/joint`` and ``submap/pose_graph``: submap SLAM with the two fusions, a submap closed
  at 30 landmarks or 500 steps (the step bound matters only on MRCLAM, whose 15 landmarks never
  fill a submap: one submap of the whole run would need a dense Hessian of every pose);
- ``dc/tree``: Divide and Conquer SLAM, the same local maps joined by the EKF map-joining
  equations in a binary tree (``docs/dc.md``; sequential joining is in ``benchmarks/dc.py``);
- ``fastslam1/known`` and ``fastslam2/known``: FastSLAM 1.0 and 2.0 with 100 particles
  (``docs/fastslam.md``), on the first seed of each world only (``FASTSLAM_SEEDS``: a step costs
  10–20 ms whatever the map's size);
- ``isam2/default``: GTSAM iSAM2 on the full problem, updated at every step;
- ``batch/default``: batch Levenberg–Marquardt on the full problem, the accuracy ceiling.

Datasets:

- **simulated worlds of growing size**: the procedural road lattice of ``benchmarks/scaling.py``
  (``sim:procedural`` with its world, :data:`submap_slam.bench.SCALING_WORLD`: a fast robot, a
  dense band of landmarks, 0.1 s steps;
  one pass of the route, 8–10 steps per landmark) with ``n_landmarks`` = ``--sizes``, seeds
  ``--seeds``;
- **real data with ground truth** (seed 0 only, the loaders are deterministic): UTIAS MRCLAM
  dataset 1, robot 1 (``mrclam:mrclam/MRCLAM_Dataset1#1``, its first ``MRCLAM_SECONDS`` s:
  50 Hz odometry, 15 barcoded landmarks; Vicon truth) and the I-SLSJF 535-step simulated world
  (``islsjf:islsjf/535_data_5_local_maps``); a dataset whose folder is missing under
  ``submap_slam.datasets.data_dir()`` is skipped with a note.

**EKF rule**: the EKF costs O(n²) per step; it runs on worlds of at most ``--ekf-max-landmarks``
(default 1000) landmarks — 72 s on the 923-landmark world (8469 steps) in the scaling benchmark,
about 10 minutes predicted at 2000 — and is skipped (with a note) on larger ones.

Reported per dataset and method (means over seeds; :func:`submap_slam.reporting.report.summarise`):
ATE (position RMSE after SE(2) alignment) and its ratio to the batch run of the same dataset and
seed, landmark RMSE, robot ANEES (a run's NEES averaged over its steps, χ²₃: 3 when consistent)
and landmark ANEES (χ²₂: 2), total time (steps and ``finalize``), worst step, peak resident
memory of the cell.

Run from the repository root::

    python benchmarks/compare.py              # full run, ~25 minutes on 2 cores (iSAM2 at 1000 landmarks: 2/3 of it)
    python benchmarks/compare.py --quick      # smoke run, < 3 minutes (writes to --out too)

Outputs (``--out``, default ``benchmarks/results``): ``compare.jsonl`` (one row per cell, the
harness's format), ``compare.md`` (the table), ``compare.png`` (ATE ratio and times against the
world size), ``compare.html`` (the self-contained report of
:func:`submap_slam.reporting.report.html_report`) and, when a headless Chromium or Firefox is
installed, ``compare_html.png`` (its screenshot).
"""

from __future__ import annotations

import math
import shutil
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from submap_slam.bench import (SCALING_WORLD, benchmark_parser, cpus_line, default_text, fmt_load, load_average,
                               machine_info, versions_text)

WORLD: dict[str, Any] = SCALING_WORLD  # the procedural world of benchmarks/scaling.py

SIZES, QUICK_SIZES = (100, 300, 1000), (100, 300)
SEEDS, QUICK_SEEDS = (0, 1, 2), (0,)
EKF_MAX_LANDMARKS = 1000
MRCLAM_SECONDS, QUICK_MRCLAM_SECONDS = 600.0, 120.0
KNOWN: dict[str, Any] = {"mode": "known"}
CLOSING: dict[str, Any] = {"max_landmarks": 30, "max_steps": 500}
FASTSLAM_PARTICLES = 100  # the toolbox's FastSLAM
FASTSLAM_SEEDS = 1  # FastSLAM runs the first seed of a world only: 10-20 ms a step at 100 particles

COLUMNS = [
    ("dataset", "dataset", ""),
    ("name", "method", ""),
    ("runs", "runs", "d"),
    ("landmarks", "landmarks in map", ".0f"),
    ("steps", "steps", ".0f"),
    ("ate", "ATE [m]", ".4f"),
    ("ate_ratio", "ATE / batch", ".2f"),
    ("landmark_rmse", "landmark RMSE [m]", ".4f"),
    ("pose_nees", "robot ANEES", ".2f"),
    ("landmark_nees", "landmark ANEES", ".2f"),
    ("total_time", "total [s]", ".2f"),
    ("step_max_ms", "worst step [ms]", ".1f"),
    ("peak_rss_mb", "peak RSS [MB]", ".0f"),
]


def variants():
    """The method variants of the comparison (see the module docstring)."""
    from submap_slam.harness import Variant

    submap = {"local": {"association": KNOWN}, "closing": CLOSING}
    return [
        Variant("ekf", {"association": KNOWN}, "known"),
        Variant("submap", {**submap, "fusion": "joint"}, "joint"),
        Variant("submap", {**submap, "fusion": "pose_graph"}, "pose_graph"),
        Variant("dc", {"local": {"association": KNOWN}, "closing": CLOSING}, "tree"),
        Variant("fastslam1", {"association": KNOWN, "particles": FASTSLAM_PARTICLES}, "known"),
        Variant("fastslam2", {"association": KNOWN, "particles": FASTSLAM_PARTICLES}, "known"),
        Variant("isam2"),
        Variant("batch"),
    ]


@dataclass(frozen=True)
class World:
    """A dataset of the comparison.

    Attributes:
        label: its name in the results.
        spec: ``KIND:ARG`` (:func:`submap_slam.datasets.load_dataset`).
        options: the spec's configuration fields.
        size: the target landmark count of a simulated world (the x axis of the plot and the
            EKF rule); ``None`` for a real dataset.
        seeds: the seeds it runs with.
    """

    label: str
    spec: str
    options: dict[str, Any] = field(default_factory=dict)
    size: int | None = None
    seeds: tuple[int, ...] = (0,)


def worlds(sizes, seeds, mrclam_seconds: float) -> tuple[list[World], list[str]]:
    """The simulated worlds, then the real datasets whose folder exists; and notes on those skipped."""
    from submap_slam.datasets import data_dir

    out = [World(f"procedural n={n}", "sim:procedural", {**WORLD, "n_landmarks": n}, n, tuple(seeds)) for n in sizes]
    notes = []
    for label, spec, folder, options in (
        (f"MRCLAM 1, robot 1, first {mrclam_seconds:g} s", "mrclam:mrclam/MRCLAM_Dataset1#1", "mrclam/MRCLAM_Dataset1",
         {"max_duration": mrclam_seconds}),
        ("I-SLSJF 535 steps", "islsjf:islsjf/535_data_5_local_maps", "islsjf/535_data_5_local_maps", {}),
    ):
        if (data_dir() / folder).is_dir():
            out.append(World(label, spec, options))
        else:
            notes.append(f"{label} skipped: {folder} not found in the data folder (set SUBMAP_SLAM_DATA)")
    return out, notes


def cells(world_list: list[World], ekf_max_landmarks: int) -> tuple[list, list[str]]:
    """Every (world, seed, variant) cell, without the EKF on worlds over ``ekf_max_landmarks``;
    and a note per world where the EKF is skipped."""
    from submap_slam.harness import Cell, DatasetSpec

    out, notes = [], []
    for world in world_list:
        spec = DatasetSpec(world.spec, world.options, label=world.label)
        ekf = world.size is None or world.size <= ekf_max_landmarks
        if not ekf:
            notes.append(f"ekf skipped on {world.label}: more than {ekf_max_landmarks} landmarks (O(n²) per step)")
        for i, seed in enumerate(world.seeds):
            out += [Cell(spec, v, seed) for v in variants() if (ekf or v.method != "ekf")
                    and (i < FASTSLAM_SEEDS or not v.method.startswith("fastslam"))]
    return out, notes


def summarise(rows: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """:func:`submap_slam.reporting.report.summarise` of the rows, with the method name, the mean
    landmark and step counts and the worst step in ms."""
    import numpy as np

    from submap_slam.reporting.report import summarise as report_summarise

    out = []
    for s in report_summarise(rows):
        ok = [r for r in rows if (r["dataset"], r["method"], r["variant"]) == (s["dataset"], s["method"], s["variant"])
              and not r["error"]]
        s["name"] = f"{s['method']}/{s['variant']}"
        for key in ("landmarks", "steps"):
            s[key] = float(np.mean([r[key] for r in ok])) if ok else math.nan
        s["step_max_ms"] = 1e3 * s["step_max"]
        out.append(s)
    return out


def _span(rows: list[dict[str, Any]]) -> dict[str, Any]:
    """When the cells ran: the first start, the last end (UTC, to the second) and the seconds between."""
    from datetime import datetime

    starts = [datetime.fromisoformat(r["started_at"]) for r in rows if r["started_at"]]
    ends = [datetime.fromisoformat(r["finished_at"]) for r in rows if r["finished_at"]]
    if not starts or not ends:
        return {"first_start": "–", "last_end": "–", "span_seconds": math.nan}
    first, last = min(starts), max(ends)
    return {"first_start": f"{first:%Y-%m-%d %H:%M:%S}", "last_end": f"{last:%H:%M:%S}",
            "span_seconds": (last - first).total_seconds()}


def write_markdown(path: Path, table_rows: list[dict[str, Any]], settings: dict[str, Any], info: dict[str, Any],
                   notes: list[str], failures: list[dict[str, Any]], wall: float) -> str:
    """Write ``compare.md``; returns its table."""
    from submap_slam.reporting.tables import markdown_table

    table = markdown_table(table_rows, COLUMNS)
    lines = [
        "# Side by side: EKF, submap SLAM, iSAM2 and the batch optimum",
        "",
        f"`python benchmarks/compare.py{' --quick' if settings['quick'] else ''}`: known data association; "
        f"simulated worlds `sim:procedural` with `{settings['world']}` and `n_landmarks` ∈ {list(settings['sizes'])}, "
        f"seeds {list(settings['seeds'])}; real datasets (seed 0): {', '.join(settings['real']) or 'none'}. "
        f"Submap closing policy `{CLOSING}`. Results of every cell: `compare.jsonl`; report: `compare.html`.",
        "",
        table,
        "",
        "- *ATE*: position RMSE after SE(2) alignment; *ATE / batch*: each run's ATE over the batch LM run's on the same "
        "dataset and seed (the maximum-likelihood optimum), averaged over seeds. *landmark RMSE*: by true id, after the "
        "same alignment.",
        "- *robot ANEES*: a run's robot NEES averaged over its steps (χ²₃: 3 when consistent), mean over seeds; "
        "*landmark ANEES*: over the final map's landmarks (χ²₂: 2). The EKF's trajectory is filtered, the others' "
        "smoothed.",
        "- *total*: `Result.total_time` (every step plus `finalize`), mean over seeds; *worst step*: the slowest "
        "`process` call over the seeds (batch's steps only store factors: its solve is in `finalize`, in *total*). "
        "Two cells run at a time on the machine below: compare ratios.",
        "- *peak RSS*: the largest, over the seeds, of the worker process's resident high-water mark during the cell "
        "(the harness resets it when the cell starts; interpreter and dataset included). A pool worker runs many "
        "cells and does not give all freed memory back to the system, so a cell's figure includes what its worker "
        "kept from the larger cells before it: read it as an upper bound (the real datasets run last).",
        "- MRCLAM dataset 1 has two landmarks (subjects 11 and 17) whose surveyed positions are swapped with respect "
        "to their measurements (see `submap_slam/datasets/mrclam.py`): they dominate its landmark RMSE and landmark "
        "ANEES for every method.",
        "",
        "![ATE ratio and time against world size](compare.png)",
        "",
    ]
    if notes:
        lines += ["## Notes", "", *[f"- {n}" for n in notes], ""]
    if failures:
        lines += ["## Failed cells", "", *[f"- {r['dataset']} · {r['method']}/{r['variant']} · seed {r['seed']}: "
                                           f"{r['error']}" for r in failures], ""]
    lines += [
        "## Machine",
        "",
        cpus_line(info),
        f"- {versions_text(info)}; {settings['workers']} worker processes",
        f"- load average (1, 5, 15 min) at the start of this invocation: {fmt_load(info['load_average_start'])}, "
        f"at its end: {fmt_load(info.get('load_average_end'))}",
        f"- wall time of this invocation: {wall:.0f} s ({settings['computed']} cells computed, the others read from "
        f"`compare.jsonl`); the cells ran from {settings['first_start']} to {settings['last_end']} UTC "
        f"({settings['span_seconds']:.0f} s), their own wall times add up to {settings['cell_seconds']:.0f} s",
        "",
    ]
    path.write_text("\n".join(lines))
    return table


def plot(path: Path, table_rows: list[dict[str, Any]], world_list: list[World]) -> None:
    """ATE / batch, total time and worst step (log scales) against the size of the simulated
    worlds (landmarks in the batch solution's map), one line per method."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np
    from matplotlib.ticker import NullFormatter, ScalarFormatter

    sims = [w.label for w in world_list if w.size is not None]
    present = {r["name"] for r in table_rows}
    names = [f"{v.method}/{v.label}" for v in variants() if f"{v.method}/{v.label}" in present]
    by = {(r["dataset"], r["name"]): r for r in table_rows}
    sizes = np.array([by.get((w, "batch/default"), {}).get("landmarks", math.nan) for w in sims], dtype=float)
    fig, axes = plt.subplots(1, 3, figsize=(16, 4.6))
    panels = [("ate_ratio", "ATE / batch optimum"), ("total_time", "total time [s]"), ("step_max_ms", "worst step [ms]")]
    for ax, (key, title) in zip(axes, panels):
        for i, name in enumerate(names):
            values = np.array([by.get((w, name), {}).get(key, math.nan) for w in sims], dtype=float)
            ax.plot(sizes, values, "o-", color=f"C{i}", label=name)
        ax.set(xscale="log", yscale="log", xlabel="landmarks in the map", title=title)
        ax.yaxis.set_major_formatter(ScalarFormatter())
        ax.yaxis.set_minor_formatter(NullFormatter())
        ticks = sizes[np.isfinite(sizes)]
        ax.set_xticks(ticks, [f"{t:.0f}" for t in ticks])
        ax.xaxis.set_minor_formatter(NullFormatter())
        ax.grid(True, which="both", alpha=0.3)
    axes[0].axhline(1.0, color="k", lw=0.6, ls=":")
    axes[0].legend(fontsize=9)
    fig.suptitle("Procedural worlds of growing size (means over seeds)")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def screenshot(html: Path, png: Path) -> str | None:
    """Screenshot ``html`` into ``png`` with a headless Chromium or Firefox if one is installed;
    returns the browser used, or ``None`` (none installed, or it failed)."""
    for browser in ("chromium", "chromium-browser", "google-chrome", "firefox"):
        exe = shutil.which(browser)
        if exe is None:
            continue
        if browser == "firefox":
            command = [exe, "--headless", "--window-size=1400,2400", "--screenshot", str(png), html.resolve().as_uri()]
        else:
            command = [exe, "--headless", "--disable-gpu", "--no-sandbox", "--hide-scrollbars",
                       "--window-size=1400,2400", f"--screenshot={png}", html.resolve().as_uri()]
        done = subprocess.run(command, capture_output=True, timeout=120)
        return browser if done.returncode == 0 and png.exists() else None
    return None


def compare(world_list: list[World], out: Path, workers: int = 2, ekf_max_landmarks: int = EKF_MAX_LANDMARKS,
            settings: dict[str, Any] | None = None, notes: list[str] | None = None,
            progress: bool = True) -> dict[str, Any]:
    """Run (or resume) the sweep into ``out/compare.jsonl`` and write ``compare.md``, ``.png``,
    ``.html`` (and the screenshot when a browser is installed).

    Returns ``rows`` (the sweep's rows, with the ratios to batch), ``table`` (the summary rows),
    ``text`` (the markdown table), ``computed`` (cells run by this call) and ``notes``.
    """
    from submap_slam.harness import run_sweep
    from submap_slam.reporting.report import html_report

    t0 = time.perf_counter()
    info = machine_info()
    sweep_cells, skipped = cells(world_list, ekf_max_landmarks)
    notes = [*(notes or []), *skipped]
    out.mkdir(parents=True, exist_ok=True)
    sweep = run_sweep(sweep_cells, out / "compare.jsonl", workers=workers, progress=progress)
    info["load_average_end"] = load_average()
    table_rows = summarise(sweep.rows)
    html = html_report(sweep.rows, out / "compare.html", title="submap_slam: EKF vs submap vs iSAM2 vs batch")
    browser = screenshot(html, out / "compare_html.png")
    notes.append(f"screenshot of compare.html by headless {browser}: compare_html.png" if browser else
                 "no headless browser (chromium, chromium-browser, google-chrome, firefox) installed: no screenshot "
                 "of compare.html")
    settings = {**(settings or {}), "workers": workers, "computed": len(sweep.computed),
                "cell_seconds": sum(r["wall_time"] for r in sweep.rows if math.isfinite(r["wall_time"])),
                **_span(sweep.rows),
                "real": [w.spec for w in world_list if w.size is None]}
    failures = [r for r in sweep.rows if r["error"]]
    text = write_markdown(out / "compare.md", table_rows, settings, info, notes, failures, time.perf_counter() - t0)
    plot(out / "compare.png", table_rows, world_list)
    return {"rows": sweep.rows, "table": table_rows, "text": text, "computed": sweep.computed, "notes": notes}


def main(argv: list[str] | None = None) -> int:
    parser = benchmark_parser(__doc__, __file__, f"two sizes, one seed, MRCLAM's first {QUICK_MRCLAM_SECONDS:g} s")
    parser.add_argument("--sizes", type=int, nargs="+", metavar="N",
                        help=f"landmarks of the simulated worlds {default_text(SIZES, QUICK_SIZES)}")
    parser.add_argument("--seeds", type=int, nargs="+", metavar="SEED",
                        help=f"seeds of the simulated worlds {default_text(SEEDS, QUICK_SEEDS)}")
    parser.add_argument("--ekf-max-landmarks", type=int, default=EKF_MAX_LANDMARKS, metavar="N",
                        help=f"no EKF on simulated worlds with more landmarks {default_text(EKF_MAX_LANDMARKS)}")
    parser.add_argument("--workers", type=int, default=2, help=f"worker processes {default_text(2)}")
    args = parser.parse_args(argv)
    sizes = tuple(args.sizes or (QUICK_SIZES if args.quick else SIZES))
    seeds = tuple(args.seeds or (QUICK_SEEDS if args.quick else SEEDS))
    world_list, notes = worlds(sizes, seeds, QUICK_MRCLAM_SECONDS if args.quick else MRCLAM_SECONDS)
    print(f"compare: {[w.label for w in world_list]} × {[f'{v.method}/{v.label}' for v in variants()]}", flush=True)
    settings = {"quick": args.quick, "sizes": sizes, "seeds": seeds, "world": WORLD}
    result = compare(world_list, args.out, args.workers, args.ekf_max_landmarks, settings, notes)
    print("\n" + result["text"] + "\n\n" + "\n".join(result["notes"]), flush=True)
    print(f"wrote {args.out}/compare.jsonl, .md, .png, .html", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
