"""What the benchmark scripts under ``benchmarks/`` share (no GTSAM import: cheap to load anywhere).

- **One measurement in a fresh interpreter** of the script itself, so that it has its own memory
  high-water mark and can be killed at a time limit: the parent calls :func:`run_child` (a
  :class:`ChildRun` back: the child's JSON row, or how it ended, its stderr and its last progress
  report; a line on stdout every minute while it runs); the script's ``main`` declares the hidden
  options with :func:`add_child_options` and hands the call to its measurement with
  :func:`serve_child`.
- **Several measurements on a process pool**: :func:`pool_map` (spawned workers; a worker that
  dies becomes a failure row, the others go on).
- **Figures of this process**: :func:`peak_rss_mb` (and :func:`reset_peak_rss`),
  :func:`cpu_seconds`, :func:`time_cpu_of_steps` (thread CPU time of every ``process`` call).
- **Results files**: :func:`json_safe` / :func:`write_json` (strict JSON: NaN and inf as
  ``null``), :func:`machine_info` with :func:`load_average`, and the text of the markdown
  reports' machine section (:func:`cpus_line`, :func:`versions_text`, :func:`load_text`,
  :func:`fmt_load`); :func:`strip_folder` (no machine paths in the results).
- **Options**: :func:`benchmark_parser`, the ``--help`` of every script (its docstring) with
  ``--quick`` and ``--out``; :func:`default_text`, the defaults in an option's help.
- **Data**: :data:`FAST_WORLD` and :data:`SCALING_WORLD`, the procedural worlds of the scaling
  benchmarks, and :func:`first_steps` (a dataset cut after its first steps).
"""

from __future__ import annotations

import argparse
import concurrent.futures
import json
import math
import multiprocessing
import os
import platform
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass, replace
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path
from typing import Any

__all__ = [
    "FAST_WORLD",
    "SCALING_WORLD",
    "ChildRun",
    "run_child",
    "add_child_options",
    "serve_child",
    "pool_map",
    "peak_rss_mb",
    "reset_peak_rss",
    "cpu_seconds",
    "time_cpu_of_steps",
    "json_safe",
    "write_json",
    "machine_info",
    "load_average",
    "fmt_load",
    "cpus_line",
    "versions_text",
    "load_text",
    "strip_folder",
    "benchmark_parser",
    "default_text",
    "first_steps",
]

FAST_WORLD: dict[str, Any] = {
    "speed": 15.0,  # m/s; with dt, 6 m per step: a landmark is seen ~4-5 times per drive-by
    "dt": 0.4,  # s
    "max_turn_rate": 1.5,  # rad/s, so that the robot turns the corners at that speed
    "landmark_density": 0.03,  # per m² of the road band: ~12.7 detections per step
}
"""``ProceduralWorldConfig`` fields of ``benchmarks/ekf_scaling.py``: a fast robot and a denser band
of landmarks than the defaults (0.2 m per step and ~4 detections per step: one pass of the
2000-landmark world is then 340 000 steps; with these ~4800), so that a couple of thousand steps
put ~1500 landmarks into the map. The detections per step (the rows of each update) are the same
for every world size."""

SCALING_WORLD: dict[str, Any] = {**FAST_WORLD, "dt": 0.1}
""":data:`FAST_WORLD` with a 0.1 s control interval (1.5 m per step, each landmark seen ~16 times
per drive-by; one pass of the route is 8-10 steps per landmark): ``benchmarks/scaling.py`` and
``benchmarks/compare.py``."""

HEARTBEAT_S = 60.0
"""Seconds between the lines :func:`run_child` prints while a child runs."""


# --------------------------------------------------------------------------- one measurement, fresh interpreter


@dataclass
class ChildRun:
    """How a child of :func:`run_child` ended.

    Attributes:
        row: what the child's measurement returned (parsed JSON); ``None`` unless it exited 0.
        timed_out: it ran past the time limit and was killed.
        returncode: its exit code; ``None`` when it was killed at the time limit.
        stderr: everything it wrote to stderr.
        progress: the last progress report it wrote (``run_child(progress=True)``), or ``None``.
        wall_s: wall time from its start to its end, s.
    """

    row: dict[str, Any] | None
    timed_out: bool
    returncode: int | None
    stderr: str
    progress: dict[str, Any] | None
    wall_s: float

    def outcome_row(self, timeout: float) -> dict[str, Any]:
        """The child's row, or a row whose ``status`` says how it ended (killed at ``timeout`` s,
        or crashed: its exit code, the last line of its stderr, and ``stderr_tail``, the last 30)."""
        if self.timed_out:
            return {"status": f"killed after {timeout:.0f} s (time limit)"}
        if self.returncode:
            lines = [ln for ln in self.stderr.splitlines() if ln.strip()]
            return {"status": f"crashed (exit {self.returncode}): {lines[-1][:200] if lines else 'no message'}",
                    "stderr_tail": "\n".join(lines[-30:])}
        return self.row


def run_child(script: str | os.PathLike, spec: dict[str, Any], timeout: float, *, progress: bool = False,
              label: str = "", heartbeat_s: float = HEARTBEAT_S) -> ChildRun:
    """Run ``python script --_child SPEC`` (the script's :func:`serve_child`) in a fresh interpreter.

    Args:
        script: the benchmark script (usually ``__file__``).
        spec: the JSON-able description of the measurement, handed to the child's ``measure``.
        timeout: s; the child is killed after it.
        progress: give the child a progress file (``measure(spec, progress_path)``) and read its
            last content back (:attr:`ChildRun.progress`): a killed run can say how far it got.
        label: names the run in the lines printed every ``heartbeat_s`` seconds while it runs
            (elapsed time, and the steps done when the progress file has them).
    """
    with tempfile.TemporaryDirectory() as tmp:
        out, err_path, progress_path = Path(tmp) / "row.json", Path(tmp) / "stderr.txt", Path(tmp) / "progress.json"
        cmd = [sys.executable, os.path.abspath(script), "--_child", json.dumps(spec), "--_child-out", str(out)]
        if progress:
            cmd += ["--_child-progress", str(progress_path)]
        t0 = time.perf_counter()
        with open(err_path, "w") as err_file:
            proc = subprocess.Popen(cmd, stderr=err_file)
            try:
                returncode = _wait(proc, t0, timeout, heartbeat_s, label, progress_path)
            except BaseException:  # interrupted: do not leave the child running
                proc.kill()
                proc.wait()
                raise
        wall = time.perf_counter() - t0
        last = json.loads(progress_path.read_text()) if progress_path.exists() else None
        row = json.loads(out.read_text()) if returncode == 0 else None
        return ChildRun(row, returncode is None, returncode, err_path.read_text(), last, wall)


def _wait(proc: subprocess.Popen, t0: float, timeout: float, heartbeat_s: float, label: str,
          progress_path: Path) -> int | None:
    """The exit code of ``proc``, or ``None`` after killing it at ``timeout`` s from ``t0``;
    a line on stdout every ``heartbeat_s`` seconds meanwhile."""
    next_beat = t0 + heartbeat_s
    while True:
        now = time.perf_counter()
        if now - t0 >= timeout:
            proc.kill()
            proc.wait()
            return None
        try:
            return proc.wait(timeout=max(0.0, min(t0 + timeout, next_beat) - now))
        except subprocess.TimeoutExpired:
            pass
        if time.perf_counter() >= next_beat:
            next_beat += heartbeat_s
            elapsed = time.perf_counter() - t0
            print(f"    … {label or 'run'}: {elapsed:.0f} s{_progress_text(progress_path)}", flush=True)


def _progress_text(path: Path) -> str:
    try:
        done = json.loads(path.read_text())
    except (OSError, ValueError):  # none yet, or being replaced
        return ""
    if not isinstance(done.get("steps_done"), int) or not isinstance(done.get("steps_total"), int):
        return ""
    return f", {done.get('phase', 'steps')}: {done['steps_done']:,} of {done['steps_total']:,} steps"


def add_child_options(parser: argparse.ArgumentParser) -> None:
    """The hidden options through which :func:`run_child` calls the script: ``--_child`` (the JSON
    spec), ``--_child-out`` (where the row goes) and ``--_child-progress`` (a progress file)."""
    parser.add_argument("--_child", help=argparse.SUPPRESS)
    parser.add_argument("--_child-out", type=Path, help=argparse.SUPPRESS)
    parser.add_argument("--_child-progress", type=Path, help=argparse.SUPPRESS)


def serve_child(args: argparse.Namespace, measure: Callable[..., dict[str, Any]]) -> bool:
    """When the script was started by :func:`run_child`: write ``measure(spec)`` (with a progress
    file: ``measure(spec, progress_path)``) to the out file as strict JSON and return ``True``;
    otherwise ``False`` (the script is the parent)."""
    if args._child is None:
        return False
    spec = json.loads(args._child)
    row = measure(spec) if args._child_progress is None else measure(spec, args._child_progress)
    args._child_out.write_text(json.dumps(json_safe(row), allow_nan=False))
    return True


# --------------------------------------------------------------------------- measurements on a pool


def pool_map(fn: Callable[[Any], Any], items: Iterable[Any], workers: int,
             failed: Callable[[Any, BaseException], Any]) -> Iterator[tuple[Any, Any]]:
    """``(item, fn(item))`` for every item, as they finish, on ``workers`` spawned processes.

    ``fn`` and the items must pickle; a worker that dies (a crash, out of memory) gives
    ``(item, failed(item, exc))``. Stopped early (an exception, or the iterator closed), it drops
    the items not started and waits for the running ones.
    """
    # spawn, not fork: the parent may hold threads (tqdm, BLAS) and gtsam state
    pool = concurrent.futures.ProcessPoolExecutor(max_workers=workers, mp_context=multiprocessing.get_context("spawn"))
    try:
        futures = {pool.submit(fn, item): item for item in items}
        for future in concurrent.futures.as_completed(futures):
            item = futures[future]
            try:
                yield item, future.result()
            except Exception as exc:  # BrokenProcessPool: the worker died
                yield item, failed(item, exc)
    finally:
        pool.shutdown(wait=True, cancel_futures=True)


# --------------------------------------------------------------------------- figures of this process


def reset_peak_rss() -> bool:
    """Reset the kernel's peak-RSS counter of this process (Linux ≥ 4.0); ``False`` if impossible."""
    try:
        with open("/proc/self/clear_refs", "w") as f:
            f.write("5")
        return True
    except OSError:
        return False


def peak_rss_mb() -> float:
    """Peak resident memory of this process, MB: ``VmHWM`` of ``/proc/self/status`` (since the last
    :func:`reset_peak_rss`) on Linux, else ``ru_maxrss`` (kB on Linux, bytes on macOS).

    ``VmHWM`` first: a child started by ``subprocess`` (vfork then exec) inherits its parent's
    ``ru_maxrss``, so that one would report the parent's peak when it is the larger. Resident
    memory, not :mod:`tracemalloc`: that one misses GTSAM's C++ allocations and slows the run that
    is being timed."""
    try:
        with open("/proc/self/status") as f:
            for line in f:
                if line.startswith("VmHWM:"):
                    return int(line.split()[1]) / 1024.0
    except OSError:
        pass
    import resource  # Unix only

    rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    return rss / 2**20 if sys.platform == "darwin" else rss / 1024.0


def cpu_seconds() -> float:
    """User + system CPU time of this process, s."""
    import resource  # Unix only

    usage = resource.getrusage(resource.RUSAGE_SELF)
    return usage.ru_utime + usage.ru_stime


def time_cpu_of_steps(estimator) -> list[float]:
    """Record the thread CPU time of every ``estimator.process`` call (s) in the returned list.

    The runner times each step by the wall clock; when other processes compete for the cores
    that includes the time the process was descheduled. CPU time does not (cache and memory
    bandwidth shared with them still count). The wrapper (on the instance: the library is
    untouched) costs about a microsecond per step.
    """
    cpu: list[float] = []
    process = estimator.process

    def timed(step):
        c0 = time.thread_time()
        labels = process(step)
        cpu.append(time.thread_time() - c0)
        return labels

    estimator.process = timed
    return cpu


# --------------------------------------------------------------------------- results files


def json_safe(value: Any) -> Any:
    """``value`` with NaN/inf floats replaced by ``None`` (strict JSON), in dicts, lists and tuples."""
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {k: json_safe(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [json_safe(v) for v in value]
    return value


def write_json(path: Path, value: Any, indent: int | None = None) -> None:
    """Write :func:`json_safe` of ``value`` to ``path`` (strict JSON)."""
    path.write_text(json.dumps(json_safe(value), indent=indent, allow_nan=False))


def load_average() -> list[float] | None:
    """The 1, 5 and 15 min load averages, or ``None`` where the platform has none."""
    return list(os.getloadavg()) if hasattr(os, "getloadavg") else None


def machine_info(gtsam: bool = False) -> dict[str, Any]:
    """CPUs, platform, Python, numpy, scipy and BLAS versions (``blas_threads_during_run``: 1, as
    :func:`submap_slam.runner.run` sets by default), the load average now (``load_average_start``;
    store ``load_average_end`` with :func:`load_average` when done) and, with ``gtsam``, the
    installed GTSAM version (``None`` when it is not installed)."""
    import numpy as np
    import scipy
    from threadpoolctl import threadpool_info

    blas = [f"{p.get('internal_api')} {p.get('version')} (default {p.get('num_threads')} threads)"
            for p in threadpool_info() if p.get("user_api") == "blas"]
    info = {
        "cpu_count": os.cpu_count(),
        "cpus_usable": len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else None,
        "cpu": platform.processor() or platform.machine(),
        "platform": platform.platform(),
        "python": platform.python_version(),
        "numpy": np.__version__,
        "scipy": scipy.__version__,
        "blas": blas,
        "blas_threads_during_run": 1,
        "load_average_start": load_average(),
    }
    if gtsam:
        try:
            info["gtsam"] = version("gtsam")
        except PackageNotFoundError:
            info["gtsam"] = None
    return info


def fmt_load(load: list[float] | None) -> str:
    """Load averages as ``"0.52, 0.61, 0.40"``, or ``"n/a"``."""
    return ", ".join(f"{v:.2f}" for v in load) if load else "n/a"


def cpus_line(info: dict[str, Any]) -> str:
    """The CPU line of a report's machine section (a markdown list item)."""
    return f"- CPUs: {info['cpu_count']} (usable {info['cpus_usable']}), {info['cpu']}, {info['platform']}"


def versions_text(info: dict[str, Any]) -> str:
    """``Python …, numpy …, scipy …`` of :func:`machine_info`."""
    return f"Python {info['python']}, numpy {info['numpy']}, scipy {info['scipy']}"


def load_text(info: dict[str, Any]) -> str:
    """``at start: …, at end: …``: the load averages of :func:`machine_info` (and ``load_average_end``)."""
    return f"at start: {fmt_load(info['load_average_start'])}, at end: {fmt_load(info.get('load_average_end'))}"


def strip_folder(text: str, folder: str | os.PathLike) -> str:
    """``text`` with the paths under ``folder`` made relative to it (``folder/`` removed
    wherever it occurs): results files that do not name the machine's folders."""
    return text.replace(f"{os.fspath(folder).rstrip(os.sep)}{os.sep}", "")


# --------------------------------------------------------------------------- options


def benchmark_parser(doc: str, script: str | os.PathLike, quick: str) -> argparse.ArgumentParser:
    """The argument parser of a benchmark script, with ``--quick`` and ``--out``.

    Args:
        doc: the script's docstring: its first paragraph is the description of ``--help``, its
            part from ``Run from the repository root`` on (the commands and the outputs) the epilog.
        script: the script's path (``__file__``): ``--out`` defaults to ``results`` beside it.
        quick: what ``--quick`` runs (its help).
    """
    paragraphs = doc.strip().split("\n\n")
    start = next((i for i, p in enumerate(paragraphs) if p.startswith("Run from the repository root")), len(paragraphs))
    parser = argparse.ArgumentParser(description=paragraphs[0], epilog="\n\n".join(paragraphs[start:]) or None,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--quick", action="store_true", help=f"smoke run: {quick}")
    parser.add_argument("--out", type=Path, default=Path(script).resolve().parent / "results", metavar="DIR",
                        help="output directory (default: benchmarks/results, with --quick too)")
    return parser


def default_text(default: Any, quick: Any = None) -> str:
    """The end of an option's help: ``"(default 100 300; --quick 100)"``, sequences written as on
    the command line; without ``quick``: ``"(default 100 300)"``."""

    def cli(value: Any) -> str:
        return " ".join(map(str, value)) if isinstance(value, (list, tuple)) else str(value)

    return f"(default {cli(default)}" + ("" if quick is None else f"; --quick {cli(quick)}") + ")"


# --------------------------------------------------------------------------- data


def first_steps(dataset, steps: int | None):
    """``dataset`` cut after its first ``steps`` steps (truth poses cut to match, name suffixed
    ``-first<steps>``); unchanged if ``steps`` is ``None`` or not shorter than the dataset."""
    if steps is None or steps >= len(dataset.steps):
        return dataset
    truth = None if dataset.truth is None else replace(dataset.truth, poses=dataset.truth.poses[: steps + 1])
    return replace(dataset, steps=dataset.steps[:steps], truth=truth, name=f"{dataset.name}-first{steps}")
