#!/usr/bin/env python
"""Cost of the local EKF step (the filter of every submap and of the plain ``ekf``), before and after a change.

Two measurements, each in a fresh subprocess, for the library at the working tree ("after") and,
with ``--before REV``, for the library exported from git revision ``REV`` ("before": ``git archive
REV submap_slam`` into a temporary folder put first on the child's ``PYTHONPATH``), so that the
ratios come from one run on one machine:

1. **Local step** at fixed map sizes: the ``ekf`` estimator, started at the origin with zero
   covariance as a submap's filter is (:mod:`submap_slam.estimators.submap.local`), is fed the
   steps of the procedural world (``simulate(ProceduralWorldConfig(n_landmarks=..., n_steps=...,
   **SCALING_WORLD), seed)``) and restarted whenever its map reaches ``n`` landmarks (10, 30, 60),
   so that every step runs on a map of at most ``n`` landmarks. Known association and nearest
   neighbour (ids hidden, as :func:`submap_slam.runner.run` does). Each ``process`` call is timed
   by the thread's CPU clock and by the wall clock; one BLAS thread (as ``runner.run`` sets).
2. **End to end**: ``runner.run("submap", dataset, {"local": {"association": {"mode": mode}}})`` on
   the 35,000-step, 4,000-landmark procedural world: total (``Result.total_time``), the sum of the
   step times, ``finalize`` (total − steps), the median and the worst step, the final ½χ², the
   child's CPU time for the run (``time.process_time``: less disturbed by other processes than
   the wall clock on a shared machine) and its peak RSS. With
   ``--e2e-update-every K`` also known association with ``update_every = K`` (row mode
   ``known/K``, the working tree only: a global solve every ``K`` closures).

Run from the repository root::

    python benchmarks/local_step.py --before ed49f2f   # full run, 30-60 minutes on 2 busy cores
    python benchmarks/local_step.py --before ed49f2f --e2e after   # the end-to-end world at the working tree only
    python benchmarks/local_step.py --before ed49f2f --e2e-modes known   # end to end with known association only
    python benchmarks/local_step.py --quick            # smoke run, small worlds, about a minute
    python benchmarks/local_step.py --no-local --e2e-modes known --e2e-update-every 10   # known ids, two schedules

Outputs (``--out``, default ``benchmarks/results``): ``local_step.md``, ``local_step.json``,
``local_step.png``; with ``--no-local`` (the end-to-end world only) ``local_step_e2e.md`` and
``local_step_e2e.json``.
"""

from __future__ import annotations

import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

from submap_slam.bench import (
    SCALING_WORLD,
    add_child_options,
    benchmark_parser,
    cpus_line,
    default_text,
    load_text,
    machine_info,
    peak_rss_mb,
    run_child,
    serve_child,
    versions_text,
    write_json,
)

SIZES = (10, 30, 60)
MODES = ("known", "nn")
LOCAL_WORLD, QUICK_LOCAL_WORLD = (600, 5000), (100, 300)  # (landmarks, steps) of the local-step world
E2E_WORLD, QUICK_E2E_WORLD = (4000, 35_000), (60, 300)  # of the end-to-end world
TARGETS = {"local_median_ms": 0.1, "e2e_total_s": 15.0, "e2e_worst_step_ms": 50.0}

LOCAL_COLUMNS = [
    ("version", "code", ""), ("mode", "association", ""), ("size", "map ≤", "d"),
    ("cpu_median_ms", "median CPU [ms]", ".3f"), ("cpu_p99_ms", "p99 CPU [ms]", ".3f"),
    ("cpu_max_ms", "worst CPU [ms]", ".2f"), ("wall_median_ms", "median wall [ms]", ".3f"),
    ("speedup", "median CPU before/after", ".2f"),
]
E2E_COLUMNS = [
    ("version", "code", ""), ("mode", "association", ""), ("total_s", "total [s]", ".1f"),
    ("cpu_s", "CPU [s]", ".1f"), ("steps_s", "steps [s]", ".1f"), ("finalize_s", "finalize [s]", ".1f"),
    ("median_step_ms", "median step [ms]", ".3f"), ("worst_step_ms", "worst step [ms]", ".0f"),
    ("ate_m", "ATE [m]", ".4f"), ("final_error", "final ½χ²", ".6f"), ("peak_rss_mb", "peak RSS [MB]", ".0f"),
    ("speedup", "total before/after", ".2f"), ("cpu_speedup", "CPU before/after", ".2f"), ("status", "status", ""),
]


# --------------------------------------------------------------------------- measurements (child)


def _world(landmarks: int, steps: int, seed: int):
    from submap_slam.datasets import ProceduralWorldConfig, simulate

    return simulate(ProceduralWorldConfig(n_landmarks=landmarks, n_steps=steps, **SCALING_WORLD), seed)


def measure_local(spec: dict[str, Any]) -> dict[str, Any]:
    """Per-step times of the restarted ``ekf`` (see the module docstring, item 1), one row per (mode, size)."""
    import numpy as np
    from threadpoolctl import threadpool_limits

    import submap_slam
    from submap_slam.estimators import EstimatorSetup, make_estimator

    dataset = _world(spec["landmarks"], spec["steps"], spec["seed"])
    setup = EstimatorSetup.from_dataset(dataset)
    origin = EstimatorSetup(setup.motion, setup.sensor, np.zeros(3), np.zeros((3, 3)))
    rows = []
    with threadpool_limits(limits=1, user_api="blas"):
        for mode in spec["modes"]:
            steps = dataset.steps if mode == "known" else [s.without_ids() for s in dataset.steps]
            for size in spec["sizes"]:
                config = {"association": {"mode": mode}}
                estimator = make_estimator("ekf", origin, config)
                cpu, wall = np.empty(len(steps)), np.empty(len(steps))
                for k, step in enumerate(steps):
                    c0, w0 = time.thread_time(), time.perf_counter()
                    estimator.process(step)
                    cpu[k], wall[k] = time.thread_time() - c0, time.perf_counter() - w0
                    if estimator.ekf.num_landmarks >= size:
                        estimator = make_estimator("ekf", origin, config)
                rows.append({"mode": mode, "size": size, "steps": len(steps),
                             "cpu_median_ms": 1e3 * float(np.median(cpu)),
                             "cpu_p99_ms": 1e3 * float(np.percentile(cpu, 99)),
                             "cpu_max_ms": 1e3 * float(cpu.max()),
                             "wall_median_ms": 1e3 * float(np.median(wall)),
                             "library": _library_source()})
    return {"rows": rows}


def _library_source() -> str:
    """Which ``submap_slam`` a child measured: this repository's, or an exported revision (no machine path)."""
    import submap_slam

    here = Path(submap_slam.__file__).resolve().parent
    return "this repository" if here.is_relative_to(Path(__file__).resolve().parents[1]) else "an exported revision"


def measure_e2e(spec: dict[str, Any]) -> dict[str, Any]:
    """``runner.run("submap", …)`` on the end-to-end world (item 2), one row."""
    import numpy as np

    from submap_slam import evaluation, runner

    dataset = _world(spec["landmarks"], spec["steps"], spec["seed"])
    mode, _, every = spec["mode"].partition("/")  # "known/10": known association, update_every 10
    config = {"local": {"association": {"mode": mode}}, **({"update_every": int(every)} if every else {})}
    cpu = time.process_time()
    result = runner.run("submap", dataset, config)
    cpu = time.process_time() - cpu
    steps = np.asarray(result.step_times)
    return {"mode": spec["mode"], "steps": len(steps), "total_s": float(result.total_time), "cpu_s": cpu,
            "steps_s": float(steps.sum()), "finalize_s": float(result.total_time - steps.sum()),
            "median_step_ms": 1e3 * float(np.median(steps)), "worst_step_ms": 1e3 * float(steps.max()),
            "ate_m": float(evaluation.evaluate(result, dataset)["ate"]),
            "final_error": float(result.diagnostics.get("final_error", float("nan"))),
            "peak_rss_mb": peak_rss_mb(), "status": "ok"}


def measure(spec: dict[str, Any]) -> dict[str, Any]:
    return measure_local(spec) if spec["kind"] == "local" else measure_e2e(spec)


# --------------------------------------------------------------------------- driver (parent)


def export_revision(rev: str, into: Path) -> None:
    """``git archive REV submap_slam`` unpacked into ``into`` (the "before" library)."""
    root = Path(__file__).resolve().parents[1]
    archive = subprocess.run(["git", "-C", str(root), "archive", rev, "submap_slam"], check=True,
                             capture_output=True).stdout
    subprocess.run(["tar", "-x", "-C", str(into)], input=archive, check=True)


def in_child(spec: dict[str, Any], library: Path | None, timeout: float, label: str):
    """:func:`run_child` with ``library`` (a folder holding ``submap_slam``) first on the child's path."""
    saved = os.environ.get("PYTHONPATH")
    if library is not None:
        os.environ["PYTHONPATH"] = os.pathsep.join([str(library)] + ([saved] if saved else []))
    try:
        child = run_child(__file__, spec, timeout, label=label)
    finally:
        if library is not None:
            if saved is None:
                del os.environ["PYTHONPATH"]
            else:
                os.environ["PYTHONPATH"] = saved
    sys.stderr.write(child.stderr)
    return child


def add_speedups(rows: list[dict[str, Any]], keys: tuple[str, ...], value: str, name: str = "speedup") -> None:
    """``name`` on each "after" row: the "before" row's ``value`` over its own (same ``keys``)."""
    before = {tuple(r[k] for k in keys): r for r in rows if r["version"] == "before" and r.get(value)}
    for row in rows:
        match = before.get(tuple(row[k] for k in keys))
        if row["version"] == "after" and match is not None and row.get(value):
            row[name] = match[value] / row[value]


def plot(path: Path, local_rows: list[dict[str, Any]]) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 4.5))
    for i, (version, mode) in enumerate((v, m) for v in ("before", "after") for m in MODES):
        rows = [r for r in local_rows if r["version"] == version and r["mode"] == mode]
        if rows:
            ax.plot([r["size"] for r in rows], [r["cpu_median_ms"] for r in rows], "o-" if version == "after" else "s--",
                    color=f"C{MODES.index(mode)}", label=f"{mode}, {version}: median CPU per step")
    ax.axhline(TARGETS["local_median_ms"], color="grey", ls=":", label="target 0.1 ms")
    ax.set(xlabel="landmarks in the local map (at most)", ylabel="time per step [ms]", yscale="log",
           title="Local EKF step (restarted ekf, one BLAS thread)")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    parser = benchmark_parser(__doc__, __file__, "small worlds")
    parser.add_argument("--before", metavar="REV",
                        help="git revision of the library to measure as 'before' (default: none, 'after' only)")
    parser.add_argument("--e2e", choices=("both", "after", "none"), default="both",
                        help="which versions run the end-to-end world (with --before; 'none' skips it) "
                             f"{default_text('both')}")
    parser.add_argument("--no-local", action="store_true",
                        help="skip the local-step measurement (item 1): only the end-to-end world")
    parser.add_argument("--e2e-modes", nargs="+", choices=MODES, default=list(MODES), metavar="MODE",
                        help=f"association modes of the end-to-end world ({', '.join(MODES)}) {default_text(' '.join(MODES))}")
    parser.add_argument("--e2e-update-every", type=int, metavar="K",
                        help="also run the end-to-end world with known ids and update_every = K (row 'known/K')")
    parser.add_argument("--timeout", type=float, default=1800.0, metavar="SECONDS",
                        help=f"wall time allowed per child {default_text(1800)}")
    parser.add_argument("--seed", type=int, default=0, help=f"simulation seed {default_text(0)}")
    add_child_options(parser)
    args = parser.parse_args(argv)
    if serve_child(args, measure):
        return 0
    from submap_slam.reporting.tables import markdown_table

    local_world = QUICK_LOCAL_WORLD if args.quick else LOCAL_WORLD
    e2e_world = QUICK_E2E_WORLD if args.quick else E2E_WORLD
    info, t_start = machine_info(), time.perf_counter()
    after_commit = subprocess.run(["git", "-C", str(Path(__file__).resolve().parents[1]), "describe", "--always",
                                   "--dirty"], capture_output=True, text=True, check=False).stdout.strip() or "unknown"
    local_rows: list[dict[str, Any]] = []
    e2e_rows: list[dict[str, Any]] = []
    with tempfile.TemporaryDirectory() as tmp:
        versions: list[tuple[str, Path | None]] = [("after", None)]
        if args.before:
            export_revision(args.before, Path(tmp))
            versions.insert(0, ("before", Path(tmp)))
        for version, library in [] if args.no_local else versions:
            spec = {"kind": "local", "landmarks": local_world[0], "steps": local_world[1], "seed": args.seed,
                    "modes": list(MODES), "sizes": list(SIZES)}
            child = in_child(spec, library, args.timeout, f"local steps, {version}")
            for row in (child.row or {}).get("rows", []):
                local_rows.append({"version": version, **row})
                print(f"  {version:6s} {row['mode']:5s} map ≤ {row['size']:2d}: median {row['cpu_median_ms']:.3f} ms "
                      f"CPU, p99 {row['cpu_p99_ms']:.3f}, worst {row['cpu_max_ms']:.2f}", flush=True)
        for version, library in [v for v in versions if args.e2e == "both" or args.e2e == v[0]]:
            extra = [f"known/{args.e2e_update_every}"] if args.e2e_update_every and version == "after" else []
            for mode in [*args.e2e_modes, *extra]:
                spec = {"kind": "e2e", "landmarks": e2e_world[0], "steps": e2e_world[1], "seed": args.seed, "mode": mode}
                child = in_child(spec, library, args.timeout, f"end to end, {mode}, {version}")
                row = {"version": version, "mode": mode, **child.outcome_row(args.timeout)}
                e2e_rows.append(row)
                print(f"  {version:6s} {mode:5s} end to end: {row.get('total_s', float('nan')):.1f} s total, "
                      f"worst step {row.get('worst_step_ms', float('nan')):.0f} ms ({row['status']})", flush=True)
    add_speedups(local_rows, ("mode", "size"), "cpu_median_ms")
    add_speedups(e2e_rows, ("mode",), "total_s")
    add_speedups(e2e_rows, ("mode",), "cpu_s", "cpu_speedup")
    total_wall = time.perf_counter() - t_start

    local_table = markdown_table(local_rows, LOCAL_COLUMNS) if local_rows else "(not run)"
    e2e_table = markdown_table(e2e_rows, E2E_COLUMNS) if e2e_rows else "(not run)"
    settings = {"quick": args.quick, "before": args.before, "e2e": args.e2e, "e2e_modes": args.e2e_modes,
                "e2e_update_every": args.e2e_update_every,
                "local": not args.no_local,
                "seed": args.seed, "world": SCALING_WORLD,
                "local_world": local_world, "e2e_world": e2e_world, "sizes": list(SIZES), "targets": TARGETS,
                "after_commit": after_commit}
    lines = [
        "# Local EKF step: cost before and after",
        "",
        (f"`python benchmarks/local_step.py{' --quick' if args.quick else ''}"
         f"{f' --before {args.before}' if args.before else ''}{f' --e2e {args.e2e}' if args.e2e != 'both' else ''}"
         f"{f' --e2e-modes {chr(32).join(args.e2e_modes)}' if list(args.e2e_modes) != list(MODES) else ''}"
         f"{' --no-local' if args.no_local else ''}{f' --e2e-update-every {args.e2e_update_every}' if args.e2e_update_every else ''}`. "
         f"\"before\": the library of git revision `{args.before}`; \"after\": the working tree at "
         f"`{settings['after_commit']}`. Ratios are from this one run."),
        "",
        (f"## Local step (procedural world, {local_world[0]} landmarks, {local_world[1]} steps; `ekf` restarted "
         "at the origin when its map reaches the size)"),
        "",
        local_table,
        "",
        (f"Target: median ≤ {TARGETS['local_median_ms']} ms at 30 landmarks. CPU: the thread's CPU clock around "
         "each `process` call (other processes on the machine inflate the wall clock more)."),
        "",
        f"## End to end (`runner.run(\"submap\", …)`, procedural world, {e2e_world[0]} landmarks, {e2e_world[1]} steps)",
        "",
        e2e_table,
        "",
        (f"Targets: total ≤ {TARGETS['e2e_total_s']:.0f} s, worst step ≤ {TARGETS['e2e_worst_step_ms']:.0f} ms. "
         "*finalize* = total − steps (the global solve and covariances, `fusion/`); the worst steps are "
         "submap closures (refinement, fusion update, loop matching), not local filter steps."),
        "",
        "## Machine",
        "",
        cpus_line(info),
        f"- {versions_text(info)}",
        f"- load average (1, 5, 15 min) {load_text(info)}",
        f"- total wall time of the benchmark: {total_wall:.0f} s",
        "",
    ]
    args.out.mkdir(parents=True, exist_ok=True)
    stem = "local_step_e2e" if args.no_local else "local_step"  # an end-to-end-only run keeps the local results
    (args.out / f"{stem}.md").write_text("\n".join(lines))
    write_json(args.out / f"{stem}.json", {"settings": settings, "machine": info, "total_wall_s": total_wall,
                                           "local": local_rows, "end_to_end": e2e_rows}, indent=2)
    written = [args.out / f"{stem}.md", args.out / f"{stem}.json"]
    if local_rows:
        plot(args.out / f"{stem}.png", local_rows)
        written.append(args.out / f"{stem}.png")
    print("\n".join(lines))
    print("wrote " + ", ".join(str(p) for p in written))
    return 0


if __name__ == "__main__":
    sys.exit(main())
