#!/usr/bin/env python
"""Total cost of Divide and Conquer SLAM against the size of the map, beside the plain EKF, sequential map joining and submap joining.

For each world size ``n`` the script simulates the procedural road-lattice world of the scaling
benchmark (``simulate(ProceduralWorldConfig(n_landmarks=n, **SCALING_WORLD), seed)``, one pass of
its route: 8-10 steps per landmark) and runs, each in a fresh subprocess of this script, with
known data association:

- ``ekf``: ``runner.run("ekf", dataset, {"association": {"mode": "known"}})``;
- ``sequential``: ``runner.run("dc", dataset, {"local": {"association": {"mode": "known"}},
  "schedule": "sequential"})`` (each local map joined into the one global map);
- ``dc``: the same with ``"schedule": "tree"`` (Divide and Conquer: joins in a binary tree);
- ``dc, no bases``: dc with ``"keep_bases": False`` (the joined maps do not keep each local map's
  base: 3 state numbers fewer per local map, and the trajectory is the filtered pose);
- ``submap/joint``: ``runner.run("submap", dataset, {"local": {"association": {"mode": "known"}},
  "fusion": "joint"})`` (every other setting at its default: GTSAM submap joining, final batch,
  covariances and path smoothing).

dc and sequential use the submap estimator's closing policy (at most 30 landmarks, 3° of heading
σ, one sensor range of travel per local map), so all three map-joining methods start from the
same local maps. Per run: total time (``Result.total_time``: steps plus ``finalize``), amortised
time per step (total ÷ steps), median and worst step (the worst is a big join's spike for dc),
the ATE and the mean pose NEES (``evaluation.evaluate``: ``ate``, ``pose_nees``, χ²₃ mean 3), the
landmark RMSE and NEES. The growth exponent of each method is the least-squares slope of
log(total time) against log(landmarks in the world) over the sizes ≥ ``FIT_MIN_SIZE`` (the paper's
claim: 2 for D&C, 3 for the EKF and for sequential joining, whose joins grow with the map).

A run is killed after ``--timeout`` seconds; a method whose run is killed, or whose next run the
previous two predict over the timeout, is not run at larger sizes.

Run from the repository root::

    python benchmarks/dc.py            # full run, ~15 minutes on 2 loaded cores
    python benchmarks/dc.py --quick    # smoke run, 2 small sizes, under a minute (writes to --out too)

Outputs (``--out``, default ``benchmarks/results``): ``dc.md``, ``dc.json``, ``dc.png``.
"""

from __future__ import annotations

import json
import math
import sys
import time
from pathlib import Path
from typing import Any

from submap_slam.bench import (SCALING_WORLD, add_child_options, benchmark_parser, cpus_line, default_text,
                               load_average, load_text, machine_info, peak_rss_mb, run_child, serve_child,
                               versions_text, write_json)

SIZES = (100, 200, 400, 800, 1600)
QUICK_SIZES = (40, 80)
FIT_MIN_SIZE = 200  # below, fixed per-step and per-run overheads dominate
KNOWN = {"association": {"mode": "known"}}
METHODS: list[tuple[str, str, dict[str, Any]]] = [  # (label, registry name, configuration)
    ("ekf", "ekf", KNOWN),
    ("sequential", "dc", {"local": KNOWN, "schedule": "sequential"}),
    ("dc", "dc", {"local": KNOWN, "schedule": "tree"}),
    ("dc, no bases", "dc", {"local": KNOWN, "schedule": "tree", "keep_bases": False}),
    ("submap/joint", "submap", {"local": KNOWN, "fusion": "joint"}),
]

COLUMNS = [
    ("method", "method", ""),
    ("n_target", "world target", "d"),
    ("world_landmarks", "landmarks in world", "d"),
    ("landmarks", "landmarks in map", "d"),
    ("steps", "steps", "d"),
    ("total_time_s", "total [s]", ".2f"),
    ("amortised_ms", "amortised step [ms]", ".3f"),
    ("step_median_ms", "median step [ms]", ".3f"),
    ("step_max_ms", "worst step [ms]", ".1f"),
    ("joins", "joins", "d"),
    ("ate_m", "ATE [m]", ".3f"),
    ("pose_nees", "pose NEES", ".2f"),
    ("landmark_rmse_m", "landmark RMSE [m]", ".3f"),
    ("landmark_nees", "landmark NEES", ".2f"),
    ("peak_rss_mb", "peak RSS [MB]", ".0f"),
    ("status", "status", ""),
]


# --------------------------------------------------------------------------- one run (child)


def measure(n: int, method: str, seed: int) -> dict[str, Any]:
    """Simulate the world of ``n`` landmarks and run ``method`` (a label of :data:`METHODS`) on it."""
    import numpy as np

    from submap_slam import evaluation, runner
    from submap_slam.datasets import ProceduralWorldConfig, simulate

    name, config = next((name, config) for label, name, config in METHODS if label == method)
    dataset = simulate(ProceduralWorldConfig(n_landmarks=n, **SCALING_WORLD), seed)
    result = runner.run(name, dataset, config)
    scores = evaluation.evaluate(result, dataset)
    steps = result.step_times
    diag = result.diagnostics
    join_time = diag.get("join_time")
    return {
        "method": method,
        "n_target": n,
        "world": dataset.name,
        "world_landmarks": int(len(dataset.truth.landmarks)),
        "landmarks": int(scores["landmarks"]),
        "steps": int(len(steps)),
        "total_time_s": float(result.total_time),
        "amortised_ms": 1e3 * float(result.total_time) / len(steps),
        "step_median_ms": 1e3 * float(np.median(steps)),
        "step_p99_ms": 1e3 * float(np.percentile(steps, 99)),
        "step_max_ms": 1e3 * float(np.max(steps)),
        "finalize_s": float(result.total_time - np.sum(steps)),
        "joins": int(diag["joins"]) if "joins" in diag else None,
        "join_total_s": float(np.sum(join_time)) if join_time is not None else None,
        "join_max_ms": 1e3 * float(np.max(join_time)) if join_time is not None and len(join_time) else None,
        "ate_m": float(scores["ate"]),
        "pose_nees": float(scores["pose_nees"]),
        "landmark_rmse_m": float(scores["landmark_rmse"]),
        "landmark_nees": float(scores["landmark_nees"]),
        "peak_rss_mb": peak_rss_mb(),
        "status": "ok",
    }


# --------------------------------------------------------------------------- driver (parent)


def fit_exponent(rows: list[dict[str, Any]], method: str) -> dict[str, Any] | None:
    """Least-squares slope of log(total time) against log(landmarks in the world), sizes ≥ FIT_MIN_SIZE."""
    import numpy as np

    pts = [(r["world_landmarks"], r["total_time_s"]) for r in rows
           if r["method"] == method and r["status"] == "ok" and r["n_target"] >= FIT_MIN_SIZE]
    if len(pts) < 2:
        return None
    x, y = np.log(np.array(pts, dtype=float)).T
    slope, intercept = np.polyfit(x, y, 1)
    return {"exponent": float(slope), "log_intercept_s": float(intercept), "points": len(pts),
            "sizes": [int(p[0]) for p in pts]}


def predicted_over(rows: list[dict[str, Any]], method: str, n: int, timeout: float) -> bool:
    """Whether the last two runs of ``method``, extrapolated as a power of n, predict size ``n`` over
    ``timeout``. The exponent is fitted against the worlds' landmark counts (a world's count can
    differ from its target by 15 %), then applied to the ratio of the targets."""
    ok = [r for r in rows if r["method"] == method and r["status"] == "ok"]
    if len(ok) < 2:
        return False
    (n0, t0), (n1, t1) = [(r["world_landmarks"], r["total_time_s"]) for r in ok[-2:]]
    if t0 <= 0 or t1 <= t0 or n1 <= n0:
        return False
    exponent = math.log(t1 / t0) / math.log(n1 / n0)
    return t1 * (n / ok[-1]["n_target"]) ** exponent > timeout


def ratios(rows: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """Per size, each method's total time, ATE and pose NEES over the EKF's (when the EKF ran)."""
    out = []
    for n in sorted({r["n_target"] for r in rows}):
        at = {r["method"]: r for r in rows if r["n_target"] == n and r["status"] == "ok"}
        ref = at.get("ekf")
        for method, r in at.items():
            if ref is None or method == "ekf":
                continue
            out.append({"n_target": n, "method": method, "time_ratio": r["total_time_s"] / ref["total_time_s"],
                        "ate_ratio": r["ate_m"] / ref["ate_m"], "nees_ratio": r["pose_nees"] / ref["pose_nees"]})
    return out


RATIO_COLUMNS = [("method", "method", ""), ("n_target", "world target", "d"),
                 ("time_ratio", "total time ÷ EKF", ".3f"), ("ate_ratio", "ATE ÷ EKF", ".2f"),
                 ("nees_ratio", "pose NEES ÷ EKF", ".2f")]


def _fits_text(fits: dict[str, Any]) -> list[str]:
    lines = []
    for method, fit in fits.items():
        if fit is None:
            lines.append(f"- {method}: not fitted (needs ≥ 2 completed sizes ≥ {FIT_MIN_SIZE})")
        else:
            lines.append(f"- {method}: total time ∝ n^{fit['exponent']:.2f} (worlds of {', '.join(map(str, fit['sizes']))} landmarks)")
    return lines


def write_markdown(path: Path, table: str, ratio_table: str, fits, info, settings, total_wall: float) -> None:
    lines = [
        "# Divide and Conquer SLAM: total cost against n",
        "",
        f"`python benchmarks/dc.py{' --quick' if settings['quick'] else ''}`: known association on "
        f"`simulate(ProceduralWorldConfig(n_landmarks=n, {', '.join(f'{k}={v}' for k, v in SCALING_WORLD.items())}), "
        f"seed={settings['seed']})`, one pass of the route, each run in a fresh subprocess. Configurations:",
        "",
        *[f"- `{label}`: `runner.run(\"{name}\", dataset, {json.dumps(config)})`" for label, name, config in METHODS],
        "",
        table,
        "",
        "Growth of the total time (log-log least squares over the sizes ≥ "
        f"{FIT_MIN_SIZE}; the paper's claim: 2 for D&C, 3 for the EKF):",
        "",
        *_fits_text(fits),
        "",
        "Against the plain EKF at the same size:",
        "",
        ratio_table,
        "",
        "- *total*: the step times plus `finalize` (`Result.total_time`); *amortised step*: total ÷ steps; "
        "*worst step*: the longest `process` call (for dc and sequential a step that closed a local map and "
        "joined it, for submap/joint a closure with its iSAM2 update).",
        "- *ATE*: position RMSE after SE(2) alignment of the reported trajectory; dc and sequential report the "
        "path of each local map on its base in the final map (`dc, no bases`: the filtered pose, the stack of maps "
        "composed with the open local map), submap/joint the smoothed path. "
        "*pose NEES*: mean over the steps of the robot's NEES (χ²₃: 3 when consistent); *landmark NEES*: mean "
        "over the final map's landmarks (χ²₂: 2).",
        f"- Time limit: {settings['timeout']:.0f} s per run; a method killed there, or predicted over it by its "
        "last two sizes, is not run at larger sizes.",
        "",
        "## Machine",
        "",
        cpus_line(info),
        f"- {versions_text(info)}, BLAS: {'; '.join(info['blas']) or 'unknown'}, BLAS threads during each run: 1",
        f"- load average (1, 5, 15 min) {load_text(info)} — other processes share the cores: compare ratios "
        "within this run.",
        f"- total wall time of the benchmark: {total_wall:.0f} s",
        "",
    ]
    path.write_text("\n".join(lines))


def plot(path: Path, rows: list[dict[str, Any]], fits) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    fig, (ax, ax_worst) = plt.subplots(1, 2, figsize=(12, 5))
    for i, (method, _, _) in enumerate(METHODS):
        ok = [r for r in rows if r["method"] == method and r["status"] == "ok"]
        if not ok:
            continue
        n = np.array([r["world_landmarks"] for r in ok], dtype=float)
        fit = fits.get(method)
        label = method + (f" (∝ n^{fit['exponent']:.2f})" if fit else "")
        ax.plot(n, [r["total_time_s"] for r in ok], "o-", color=f"C{i}", label=label)
        ax_worst.plot(n, [r["step_max_ms"] for r in ok], "o-", color=f"C{i}", label=f"{method}: worst step")
        ax_worst.plot(n, [r["amortised_ms"] for r in ok], "s:", mfc="none", color=f"C{i}", label=f"{method}: amortised")
    all_n = np.array([r["world_landmarks"] for r in rows if r["status"] == "ok"], dtype=float)
    if len(all_n):
        grid = np.geomspace(all_n.min(), all_n.max(), 20)
        ref = min(r["total_time_s"] for r in rows if r["status"] == "ok" and r["world_landmarks"] == all_n.min())
        for power, style in ((2, "--"), (3, "-.")):
            ax.plot(grid, ref * (grid / grid[0]) ** power, style, color="grey", lw=1, label=f"n^{power} (reference)")
    ax.set(xscale="log", yscale="log", xlabel="landmarks in the world", ylabel="total time [s]",
           title="Total cost against n (known association)")
    ax_worst.set(xscale="log", yscale="log", xlabel="landmarks in the world", ylabel="time per step [ms]",
                 title="Worst and amortised step")
    for a in (ax, ax_worst):
        a.grid(True, which="both", alpha=0.3)
        a.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    parser = benchmark_parser(__doc__, __file__, "two small sizes")
    parser.add_argument("--sizes", type=int, nargs="+", metavar="N",
                        help=f"world landmark targets {default_text(SIZES, QUICK_SIZES)}")
    parser.add_argument("--timeout", type=float, default=300.0, metavar="SECONDS",
                        help=f"wall time allowed per run {default_text(300)}")
    parser.add_argument("--seed", type=int, default=0, help=f"simulation seed {default_text(0)}")
    add_child_options(parser)
    args = parser.parse_args(argv)
    if serve_child(args, lambda spec: measure(**spec)):
        return 0

    from submap_slam.reporting.tables import markdown_table

    sizes = args.sizes or (QUICK_SIZES if args.quick else SIZES)
    t_start = time.perf_counter()
    info = machine_info(gtsam=True)
    print(f"D&C scaling: sizes {list(sizes)}, methods {[m for m, _, _ in METHODS]}, timeout {args.timeout:.0f} s per run",
          flush=True)
    rows: list[dict[str, Any]] = []
    stopped: set[str] = set()
    for n in sizes:
        for method, _, _ in METHODS:
            if method in stopped or predicted_over(rows, method, n, args.timeout):
                stopped.add(method)
                rows.append({"method": method, "n_target": n, "status": "skipped (over the time limit)"})
                continue
            child = run_child(__file__, {"n": n, "method": method, "seed": args.seed}, args.timeout,
                              label=f"{method} n={n}")
            sys.stderr.write(child.stderr[-2000:])
            row = {"method": method, "n_target": n, **child.outcome_row(args.timeout)}
            rows.append(row)
            if row["status"] != "ok":
                stopped.add(method)
                print(f"  {method:12s} n={n:5d}: {row['status']}", flush=True)
                continue
            print(f"  {method:12s} n={n:5d}: {row['landmarks']:5d} landmarks, {row['steps']} steps, total "
                  f"{row['total_time_s']:7.2f} s, worst step {row['step_max_ms']:7.1f} ms, ATE {row['ate_m']:.3f} m, "
                  f"pose NEES {row['pose_nees']:.2f}", flush=True)

    fits = {method: fit_exponent(rows, method) for method, _, _ in METHODS}
    info["load_average_end"] = load_average()
    total_wall = time.perf_counter() - t_start
    table = markdown_table(rows, COLUMNS)
    ratio_rows = ratios(rows)
    ratio_table = markdown_table(ratio_rows, RATIO_COLUMNS)
    print()
    print(table)
    print()
    print("\n".join(_fits_text(fits)))
    print()
    print(ratio_table)
    print(f"total wall time: {total_wall:.0f} s")

    args.out.mkdir(parents=True, exist_ok=True)
    settings = {"quick": args.quick, "sizes": list(sizes), "seed": args.seed, "timeout": args.timeout,
                "world": SCALING_WORLD, "methods": [{"label": m, "name": n, "config": c} for m, n, c in METHODS]}
    write_markdown(args.out / "dc.md", table, ratio_table, fits, info, settings, total_wall)
    write_json(args.out / "dc.json", {"settings": settings, "machine": info, "fits": fits, "ratios": ratio_rows,
                                      "total_wall_s": total_wall, "rows": rows}, indent=2)
    plot(args.out / "dc.png", rows, fits)
    print(f"wrote {args.out / 'dc.md'}, {args.out / 'dc.json'}, {args.out / 'dc.png'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
