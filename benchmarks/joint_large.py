#!/usr/bin/env python
"""``submap`` with ``fusion="joint"`` at its default schedule (a global iSAM2 solve at every closure)
on a large procedural world: wall time, peak memory, where the time went, ATE.

The world is the scaling benchmark's (``simulate(ProceduralWorldConfig(n_landmarks=N,
n_steps=K, **SCALING_WORLD), seed)``, :data:`submap_slam.bench.SCALING_WORLD`), known data
association, the method's defaults otherwise. The run happens in a fresh interpreter
(:func:`submap_slam.bench.run_child`: its own peak RSS, killed at ``--timeout``; a killed run
reports how many steps it had done). The issue's target: 10,000 landmarks / 100,000 steps in
under 600 s and 1 GB.

Run from the repository root::

    python benchmarks/joint_large.py            # 10,000 landmarks, 100,000 steps: about 10 minutes
    python benchmarks/joint_large.py --quick    # 300 landmarks, 3,000 steps: seconds

Outputs (``--out``, default ``benchmarks/results``): ``joint_large.md``, ``joint_large.json``,
``joint_large.png`` (the wall time of each step, closures standing out).
"""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path
from typing import Any

from submap_slam.bench import (SCALING_WORLD, add_child_options, benchmark_parser, cpus_line, default_text, load_text,
                               machine_info, peak_rss_mb, run_child, serve_child, versions_text, write_json)

FULL = {"n": 10_000, "n_steps": 100_000, "timeout": 1800.0}
QUICK = {"n": 300, "n_steps": 3_000, "timeout": 300.0}
CONFIG = {"local": {"association": {"mode": "known"}}, "fusion": "joint"}
PROGRESS_EVERY_S = 10.0


def measure(spec: dict[str, Any], progress_path: Path | None = None) -> dict[str, Any]:
    """One run of ``submap`` joint on the world of ``spec`` (``n``, ``n_steps``, ``seed``)."""
    import numpy as np

    from submap_slam import evaluation, runner
    from submap_slam.datasets import ProceduralWorldConfig, simulate
    from submap_slam.estimators import EstimatorSetup, make_estimator

    dataset = simulate(ProceduralWorldConfig(n_landmarks=spec["n"], n_steps=spec["n_steps"], **SCALING_WORLD), spec["seed"])
    estimator = make_estimator("submap", EstimatorSetup.from_dataset(dataset), CONFIG)
    process, done, last = estimator.process, [0], [0.0]

    def counted(step):  # progress for a run killed at the time limit
        labels = process(step)
        done[0] += 1
        if progress_path is not None and time.perf_counter() - last[0] > PROGRESS_EVERY_S:
            last[0] = time.perf_counter()
            progress_path.write_text(json.dumps({"steps_done": done[0], "steps_total": len(dataset.steps),
                                                 "peak_rss_mb": peak_rss_mb()}))
        return labels

    estimator.process = counted
    result = runner.run(estimator, dataset)
    d = result.diagnostics
    st = result.step_times
    return {
        **spec, "world": dataset.name, "steps": int(len(st)), "landmarks": int(len(result.landmarks)),
        "submaps": int(d.get("submaps", 0)), "total_s": float(result.total_time), "finalize_s": float(result.finalize_time),
        "fusion_s": float(d.get("time_fusion", float("nan"))), "matching_s": float(d.get("time_matching", float("nan"))),
        "step_median_ms": 1e3 * float(np.median(st)), "step_max_s": float(st.max()),
        "peak_rss_mb": peak_rss_mb(), "ate_m": float(evaluation.evaluate(result, dataset)["ate"]),
        "step_times": st.tolist(), "status": "ok",
    }


COLUMNS = [("n", "landmarks (world)", "d"), ("steps", "steps", "d"), ("submaps", "submaps", "d"),
           ("total_s", "total [s]", ".1f"), ("fusion_s", "fusion during steps [s]", ".1f"),
           ("finalize_s", "finalize [s]", ".1f"), ("step_median_ms", "median step [ms]", ".2f"),
           ("step_max_s", "worst step [s]", ".2f"), ("peak_rss_mb", "peak RSS [MB]", ".0f"), ("ate_m", "ATE [m]", ".3f"),
           ("status", "status", "")]


def _cell(value, fmt: str) -> str:
    return "–" if value is None else format(value, fmt)


def write_outputs(out: Path, row: dict[str, Any], info: dict[str, Any], quick: bool) -> None:
    out.mkdir(parents=True, exist_ok=True)
    lines = [f"# submap joint, default schedule, procedural world{' (--quick)' if quick else ''}", "",
             f"`submap` {CONFIG}, `SCALING_WORLD`, seed {row['seed']}.", "",
             "| " + " | ".join(h for _, h, _ in COLUMNS) + " |", "|" + "---|" * len(COLUMNS),
             "| " + " | ".join(_cell(row.get(k), f) for k, _, f in COLUMNS) + " |", "",
             "## Machine", "", cpus_line(info), versions_text(info), load_text(info), ""]
    (out / "joint_large.md").write_text("\n".join(lines))
    write_json(out / "joint_large.json", {"machine": info, "quick": quick, "config": CONFIG,
                                          **{k: v for k, v in row.items() if k != "step_times"}}, indent=1)
    if row.get("step_times"):
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        fig, ax = plt.subplots(figsize=(8, 4))
        ax.plot(row["step_times"], lw=0.4)
        ax.set(xlabel="step", ylabel="wall time [s]", yscale="log", title=f"joint, {row['n']} landmarks")
        fig.tight_layout()
        fig.savefig(out / "joint_large.png", dpi=120)
        plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    parser = benchmark_parser(__doc__, __file__, f"{QUICK['n']} landmarks, {QUICK['n_steps']} steps")
    parser.add_argument("--landmarks", type=int, help=f"world landmarks {default_text(FULL['n'], QUICK['n'])}")
    parser.add_argument("--steps", type=int, help=f"steps {default_text(FULL['n_steps'], QUICK['n_steps'])}")
    parser.add_argument("--timeout", type=float, help=f"s, the run is killed after it {default_text(FULL['timeout'], QUICK['timeout'])}")
    parser.add_argument("--seed", type=int, default=0, help="world seed (default 0)")
    add_child_options(parser)
    args = parser.parse_args(argv)
    if serve_child(args, measure):
        return 0
    base = QUICK if args.quick else FULL
    spec = {"n": args.landmarks or base["n"], "n_steps": args.steps or base["n_steps"], "seed": args.seed}
    timeout = args.timeout or base["timeout"]
    info = machine_info(gtsam=True)
    child = run_child(__file__, spec, timeout, progress=True, label=f"joint n={spec['n']}")
    row = {**spec, **child.outcome_row(timeout)}
    if child.progress and row.get("status") != "ok":
        row["steps"] = child.progress.get("steps_done")
        row["peak_rss_mb"] = child.progress.get("peak_rss_mb")
    row["wall_s"] = child.wall_s
    write_outputs(args.out, row, info, args.quick)
    print(", ".join(f"{h} {_cell(row.get(k), f)}" for k, h, f in COLUMNS))
    return 0


if __name__ == "__main__":
    sys.exit(main())
