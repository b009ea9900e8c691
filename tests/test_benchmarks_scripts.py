"""The benchmark scripts: benchmarks/consistency.py and benchmarks/compare.py on tiny configurations
(their outputs are well-formed and say the same thing in every file), the ``--help`` of every
script, and the helpers they share (:mod:`submap_slam.bench`)."""

import ast
import importlib
import json
import math
import os
import re
import sys
import textwrap
from dataclasses import dataclass
from html.parser import HTMLParser
from pathlib import Path

import numpy as np
import pytest

from submap_slam import bench
from submap_slam.evaluation import metrics
from submap_slam.harness import add_ratios, read_results

BENCHMARKS = Path(__file__).resolve().parents[1] / "benchmarks"
SCRIPTS = sorted(p.stem for p in BENCHMARKS.glob("*.py"))


@pytest.fixture(scope="module")
def modules():
    """Every benchmark script, imported as a module (name → module)."""
    sys.path.insert(0, str(BENCHMARKS))
    try:
        yield {name: importlib.import_module(name) for name in SCRIPTS}
    finally:
        sys.path.remove(str(BENCHMARKS))


@pytest.fixture(scope="module")
def scripts(modules):
    return modules["consistency"], modules["compare"]


def markdown_rows(text: str) -> list[dict[str, str]]:
    """The first markdown table of ``text`` as header → cell text."""
    lines = [line for line in text.splitlines() if line.startswith("|")]
    header = [c.strip() for c in lines[0].strip("|").split("|")]
    return [dict(zip(header, (c.strip() for c in line.strip("|").split("|")))) for line in lines[2:]]


def formatted(value, fmt: str) -> str:
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return "–"
    return format(value, fmt) if fmt else str(value)


def assert_table_matches(md_rows, values, columns):
    assert len(md_rows) == len(values)
    for md, row in zip(md_rows, values):
        for key, header, fmt in columns:
            assert md[header] == formatted(row.get(key), fmt), (header, md[header], row.get(key))


# --------------------------------------------------------------------------- consistency.py


CONSISTENCY_WORLDS = {"short toolbox": ("sim:toolbox", {"dt": 0.1, "observe_every": 2}),
                      "broken": ("sim:toolbox", {"dt": -1.0})}


def small_methods(consistency):
    """The script's methods, FastSLAM 1.0 alone of the two and with 10 particles instead of 100 (time:
    the script treats both alike)."""
    return {m: (name, {**config, "particles": 10} if name.startswith("fastslam") else config)
            for m, (name, config) in consistency.METHODS.items() if m != "fastslam2"}


@pytest.fixture(scope="module")
def consistency_outputs(scripts, tmp_path_factory):
    consistency = scripts[0]
    methods = small_methods(consistency)
    rows = consistency.monte_carlo(CONSISTENCY_WORLDS, methods, runs=2, workers=1, progress=False)
    out = tmp_path_factory.mktemp("consistency")
    settings = {"quick": True, "runs": 2, "workers": 1, "confidence": consistency.CONFIDENCE}
    summary, _ = consistency.write_outputs(out, rows, CONSISTENCY_WORLDS, methods, settings,
                                           {**consistency.machine_info(), "commit": "abc1234"}, wall=1.0)
    return consistency, rows, summary, out


def test_consistency_outputs_agree_with_the_runs(consistency_outputs):
    consistency, rows, summary, out = consistency_outputs
    data = json.loads((out / "consistency.json").read_text())
    md = (out / "consistency.md").read_text()
    assert (out / "consistency.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert_table_matches(markdown_rows(md), data["summary"], consistency.COLUMNS)

    lo, hi = metrics.anees_bounds(2, 3)
    lm_lo, lm_hi = metrics.anees_bounds(2, 2)
    ok = [s for s in data["summary"] if s["world"] == "short toolbox"]
    assert list(consistency.METHODS) == ["ekf", "submap", "dc", "fastslam2", "fastslam1"]
    assert [s["method"] for s in ok] == ["ekf", "submap", "dc", "fastslam1"]
    for s in ok:
        assert s["runs"] == 2 and s["failed"] == 0 and s["source"] == "this run" and s["commit"] == "abc1234"
        assert s["band"] == [lo, hi] and s["landmark_band"] == [lm_lo, lm_hi]
        assert s["band_label"] == f"[{lo:.2f}, {hi:.2f}]"
        # the summary is the ANEES of the runs' per-step NEES, recomputed here
        nees = np.array([r["pose_nees"] for r in rows if r["world"] == "short toolbox" and r["method"] == s["method"]])
        # NEES is undefined where the covariance is singular: pose 0 (zero), and for the EKF pose 1
        # (one prediction with a 2-dimensional control noise); elsewhere it is defined in every run
        if s["method"].startswith("fastslam"):  # NEES undefined where the particles coincide (no spread)
            defined = np.isfinite(nees).any(axis=0)
            assert not defined[0] and defined.mean() > 0.9
            anees = np.nanmean(nees[:, defined], axis=0)
            assert s["robot_anees"] == pytest.approx(anees.mean(), rel=1e-12)
            quarters = [np.nanmean(part) for part in np.array_split(np.where(defined, np.nanmean(nees, axis=0), np.nan), 4)]
            np.testing.assert_allclose(s["robot_quarters"], quarters, rtol=1e-12)
            assert s["ate"] < 0.5
            continue
        defined = np.isfinite(nees).all(axis=0)
        assert not defined[0] and defined[2:].all() and not np.isfinite(nees[:, ~defined]).any()
        anees = nees[:, defined].mean(axis=0)
        assert s["robot_anees"] == pytest.approx(anees.mean(), rel=1e-12)
        assert s["robot_inside"] == pytest.approx(np.mean((anees >= lo) & (anees <= hi)), rel=1e-12)
        assert s["robot_median"] == pytest.approx(np.median(nees[:, defined], axis=0).mean(), rel=1e-12)
        series = data["series"]["short toolbox"][s["method"]]
        assert series["robot_runs"] == np.where(defined, 2, 0).tolist()
        np.testing.assert_allclose(np.array(series["robot_anees"], dtype=float)[defined], anees, rtol=1e-4)
        lm = np.array([r["landmark_nees"] for r in rows if r["world"] == "short toolbox" and r["method"] == s["method"]])
        assert s["landmark_anees"] == pytest.approx(lm.mean(), rel=1e-12)
        quarters = [np.nanmean(part) for part in np.array_split(np.where(defined, nees.mean(axis=0), np.nan), 4)]
        np.testing.assert_allclose(s["robot_quarters"], quarters, rtol=1e-12)
        assert 0.0 <= s["robot_inside"] <= 1.0 and 0.0 <= s["landmark_inside"] <= 1.0
        # known association on the short toolbox world: both methods are near consistency
        assert 0.5 < s["robot_anees"] < 6.0 and s["ate"] < 0.5


def test_consistency_keeps_the_rows_of_methods_not_run(consistency_outputs, tmp_path):
    """``--methods``: the rows of the methods not run come from the earlier consistency.json, unchanged;
    a file of another configuration is refused with the field named."""
    consistency, rows, summary, out = consistency_outputs
    methods = small_methods(consistency)
    earlier = out / "consistency.json"
    kept = consistency.load_kept(earlier, CONSISTENCY_WORLDS, {"dc": methods["dc"]}, runs=2)
    assert kept["commit"] == "abc1234" and kept["methods"] == ["dc"]
    fresh = [r for r in rows if r["method"] != "dc"]
    info = {**consistency.machine_info(), "commit": "def5678"}
    settings = {"quick": True, "runs": 2, "workers": 1, "confidence": consistency.CONFIDENCE}
    merged, _ = consistency.write_outputs(tmp_path, fresh, CONSISTENCY_WORLDS, methods, settings, info, 1.0, kept)
    assert [(s["world"], s["method"]) for s in merged] == [(s["world"], s["method"]) for s in summary]
    for new, old in zip(merged, summary):
        assert new["source"] == ("kept: abc1234" if old["method"] == "dc" else "this run")
        assert new.get("robot_anees") == old.get("robot_anees") and new["runs"] == old["runs"]
    data = json.loads((tmp_path / "consistency.json").read_text())
    assert data["series"]["short toolbox"]["dc"] == json.loads(earlier.read_text())["series"]["short toolbox"]["dc"]
    assert sum(r["method"] == "dc" for r in data["runs"]) == 4 and data["settings"]["kept"]["methods"] == ["dc"]
    assert "kept from the earlier run" in (tmp_path / "consistency.md").read_text()
    with pytest.raises(ValueError, match="settings.runs is 2, this run has 3"):
        consistency.load_kept(earlier, CONSISTENCY_WORLDS, {"dc": methods["dc"]}, runs=3)
    with pytest.raises(ValueError, match="settings.methods.dc"):
        consistency.load_kept(earlier, CONSISTENCY_WORLDS, {"dc": ("dc", {})}, runs=2)
    with pytest.raises(ValueError, match="no earlier results"):
        consistency.load_kept(tmp_path / "missing.json", CONSISTENCY_WORLDS, {"dc": methods["dc"]}, runs=2)


def test_consistency_reports_failed_runs_without_stopping(consistency_outputs):
    consistency, rows, summary, out = consistency_outputs
    broken = [r for r in rows if r["world"] == "broken"]
    methods = small_methods(consistency)
    assert len(broken) == 2 * len(methods) and all("dt" in r["error"] for r in broken)
    assert [(s["runs"], s["failed"]) for s in summary if s["world"] == "broken"] == [(0, 2)] * len(methods)
    assert "## Failed runs" in (out / "consistency.md").read_text()


# --------------------------------------------------------------------------- compare.py


class _Tables(HTMLParser):
    """Row counts of the HTML report's tables, by id."""

    def __init__(self):
        super().__init__()
        self.rows: dict[str, int] = {}
        self._table = None

    def handle_starttag(self, tag, attrs):
        if tag == "table":
            self._table = dict(attrs)["id"]
            self.rows[self._table] = 0
        elif tag == "tr" and self._table:
            self.rows[self._table] += 1


def test_compare_tables_agree_with_the_results_file_and_a_rerun_resumes(scripts, tmp_path):
    compare = scripts[1]
    tiny = [compare.World(f"procedural n={n}", "sim:procedural", {**compare.WORLD, "n_landmarks": n}, n, (0,))
            for n in (30, 60)]
    first = compare.compare(tiny, tmp_path, workers=2, ekf_max_landmarks=40, settings={
        "quick": True, "sizes": (30, 60), "seeds": (0,), "world": compare.WORLD}, progress=False)
    methods = [f"{v.method}/{v.label}" for v in compare.variants()]
    assert len(first["computed"]) == 2 * len(methods) - 1  # every method on n=30, no EKF on n=60
    assert not [r for r in first["rows"] if r["error"]]
    md = (tmp_path / "compare.md").read_text()
    assert "ekf skipped on procedural n=60: more than 40 landmarks" in md

    # the markdown table holds the summary of the results file
    stored = compare.summarise(add_ratios(read_results(tmp_path / "compare.jsonl")))
    order = {(s["dataset"], s["name"]): s for s in stored}
    md_rows = markdown_rows(md)
    assert_table_matches(md_rows, [order[r["dataset"], r["method"]] for r in md_rows], compare.COLUMNS)
    names = [(r["dataset"], r["method"]) for r in md_rows]
    assert methods == ["ekf/known", "submap/joint", "submap/pose_graph", "dc/tree", "fastslam1/known", "fastslam2/known",
                       "isam2/default", "batch/default"]
    assert names[:len(methods)] == [("procedural n=30", m) for m in methods]
    for s in stored:
        if s["method"] == "batch":
            assert s["ate_ratio"] == 1.0
        assert s["runs"] == 1 and s["ate"] < 1.0 and s["total_time"] > 0 and s["peak_rss_mb"] > 50
    # isam2 minimises the batch objective: the same optimum
    assert order["procedural n=60", "isam2/default"]["ate_ratio"] == pytest.approx(1.0, abs=0.02)

    parser = _Tables()
    parser.feed((tmp_path / "compare.html").read_text())
    assert parser.rows == {"summary": 2 * len(methods), "cells": 2 * len(methods)}  # header + rows
    assert (tmp_path / "compare.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"

    again = compare.compare(tiny, tmp_path, workers=2, ekf_max_landmarks=40, settings={
        "quick": True, "sizes": (30, 60), "seeds": (0,), "world": compare.WORLD}, progress=False)
    assert again["computed"] == [] and again["text"] == first["text"]


# --------------------------------------------------------------------------- every script: --help, imports


def test_no_benchmark_script_went_missing():
    assert SCRIPTS == ["association", "compare", "consistency", "datasets", "dc", "ekf_scaling", "fastslam", "features",
                       "generalisation", "isam2_reference", "joint_large", "local_step", "multirobot", "scaling"]


@pytest.mark.parametrize("name", SCRIPTS)
def test_help_documents_every_option(modules, name, capsys):
    with pytest.raises(SystemExit) as done:
        modules[name].main(["--help"])
    assert done.value.code == 0
    text = capsys.readouterr().out
    usage, _, rest = text.partition("\n\n")
    options = sorted({word.strip("[]") for word in usage.split() if word.strip("[]").startswith("--")})
    assert {"--quick", "--out"} <= set(options) and "--_child" not in text
    listing = rest.partition("options:\n")[2].partition("\n\n")[0].splitlines()
    for option in options:  # listed with a help text after it, on its line or on the next
        row = next(i for i, line in enumerate(listing) if re.match(rf"  {option}( |$)", line))
        same_line = re.split(r"\S  +", listing[row].strip(), maxsplit=1)[1:]
        next_line = listing[row + 1].strip() if row + 1 < len(listing) else ""
        assert (same_line and same_line[0].strip()) or (next_line and not next_line.startswith("-")), (name, option)
    assert "(default" in "\n".join(listing)
    assert f"python benchmarks/{name}.py" in text  # the epilog: how to run it, what it writes


def test_no_script_imports_another():
    for path in BENCHMARKS.glob("*.py"):
        tree = ast.parse(path.read_text())
        imported = {a.name.split(".")[0] for n in ast.walk(tree) if isinstance(n, ast.Import) for a in n.names}
        imported |= {n.module.split(".")[0] for n in ast.walk(tree) if isinstance(n, ast.ImportFrom) and n.module}
        assert not imported & set(SCRIPTS), (path.name, imported & set(SCRIPTS))


def test_datasets_labels_each_run_with_the_association_it_uses(modules):
    """``submap`` and ``dc`` take the mode from their local filters' config, the EKF from its own;
    the raw Victoria Park entry runs them all without ids."""
    datasets = modules["datasets"]
    vp = next(entry for entry in datasets.ENTRIES if entry.key == "vp")
    labels = {method.method: method.association for method in vp.methods}
    assert labels == {"odometry": None, "ekf": "nn", "submap": "nn", "dc": "nn", "fastslam2": "nn"}
    assert datasets.DC.association == "known"


def test_datasets_results_name_paths_relative_to_the_data_folder(modules):
    from submap_slam.datasets import data_dir

    spec = {"spec": "islsjf:islsjf/535_data_5_local_maps", "options": {}, "steps": 20, "method": "odometry",
            "config": {}}
    row = modules["datasets"].measure(spec)
    assert row["status"] == "ok" and row["load_warnings"]
    for text in row["load_warnings"]:
        assert str(data_dir()) not in text
    assert any(text.startswith("islsjf/535_data_5_local_maps/") for text in row["load_warnings"])


# --------------------------------------------------------------------------- submap_slam.bench

CHILD = """
import argparse, json, sys, time
from submap_slam.bench import add_child_options, serve_child

def measure(spec, progress=None):
    if progress is not None:
        progress.write_text(json.dumps({"phase": "steps", "steps_done": 3, "steps_total": 10}))
    if spec["mode"] == "sleep":
        time.sleep(spec["seconds"])
    if spec["mode"] == "crash":
        sys.stderr.write("boom\\n")
        sys.exit(3)
    return {"double": 2 * spec["x"], "undefined": float("nan")}

parser = argparse.ArgumentParser()
add_child_options(parser)
assert serve_child(parser.parse_args(), measure)
"""


@pytest.fixture
def child_script(tmp_path):
    path = tmp_path / "child.py"
    path.write_text(textwrap.dedent(CHILD))
    return path


def test_run_child_returns_the_row_of_the_measurement(child_script):
    child = bench.run_child(child_script, {"mode": "ok", "x": 21}, timeout=60)
    assert child.row == {"double": 42, "undefined": None}  # strict JSON: NaN written as null
    assert child.outcome_row(60) is child.row
    assert (child.returncode, child.timed_out, child.progress) == (0, False, None)
    assert child.wall_s > 0


def test_run_child_kills_at_the_timeout_and_keeps_the_progress(child_script, capsys):
    child = bench.run_child(child_script, {"mode": "sleep", "seconds": 60}, timeout=4, progress=True,
                            label="sleeper", heartbeat_s=1.0)
    assert child.timed_out and child.returncode is None and child.row is None
    assert child.outcome_row(4) == {"status": "killed after 4 s (time limit)"}
    assert child.progress == {"phase": "steps", "steps_done": 3, "steps_total": 10}
    assert 4 <= child.wall_s < 30
    beats = [line for line in capsys.readouterr().out.splitlines() if line.startswith("    … sleeper: ")]
    assert 2 <= len(beats) <= 4 and beats[-1].endswith(", steps: 3 of 10 steps")


def test_run_child_reports_a_crash_with_its_stderr(child_script):
    child = bench.run_child(child_script, {"mode": "crash"}, timeout=60)
    assert (child.returncode, child.timed_out, child.row) == (3, False, None)
    assert "boom" in child.stderr
    row = child.outcome_row(60)
    assert row["status"].startswith("crashed (exit 3): ") and "boom" in row["stderr_tail"]


def _square_or_die(x: int) -> int:
    if x == 3:
        os._exit(1)  # the worker dies: no exception reaches the pool's future normally
    return x * x


def test_pool_map_turns_a_dead_worker_into_failure_rows():
    results = dict(bench.pool_map(_square_or_die, [1, 2, 3, 4], 2, lambda item, exc: ("failed", item)))
    assert sorted(results) == [1, 2, 3, 4]
    assert results[3] == ("failed", 3)
    for item, value in results.items():  # a broken pool fails the items it had not finished
        assert value in (item * item, ("failed", item))


def test_json_safe_and_the_text_helpers():
    assert bench.json_safe({"a": [math.nan, 1.5, (math.inf, 2)], "b": "x", "c": None}) == {
        "a": [None, 1.5, [None, 2]], "b": "x", "c": None}
    assert bench.default_text((100, 300), (100,)) == "(default 100 300; --quick 100)"
    assert bench.default_text(120) == "(default 120)"
    assert bench.fmt_load([0.5, 1.0, 2.25]) == "0.50, 1.00, 2.25" and bench.fmt_load(None) == "n/a"
    text = "/data/sets/mrclam/Robot1.dat: line 3; /data/sets/vp: ok; /data/setsX/y stays"
    expected = "mrclam/Robot1.dat: line 3; vp: ok; /data/setsX/y stays"
    assert bench.strip_folder(text, "/data/sets") == bench.strip_folder(text, Path("/data/sets/")) == expected


def test_machine_info_has_what_the_reports_print():
    info = bench.machine_info(gtsam=True)
    assert info["cpu_count"] >= 1 and info["blas_threads_during_run"] == 1 and info["gtsam"]
    assert bench.cpus_line(info).startswith(f"- CPUs: {info['cpu_count']} (usable ")
    assert bench.versions_text(info) == f"Python {info['python']}, numpy {np.__version__}, scipy {info['scipy']}"
    assert bench.load_text({**info, "load_average_end": None}).endswith(", at end: n/a")


@dataclass
class _Truth:
    poses: np.ndarray


@dataclass
class _Data:
    steps: list
    truth: _Truth | None
    name: str


def test_first_steps_cuts_the_steps_and_the_truth():
    data = _Data(list("abcde"), _Truth(np.arange(6)), "world")
    cut = bench.first_steps(data, 2)
    assert cut.steps == ["a", "b"] and cut.truth.poses.tolist() == [0, 1, 2] and cut.name == "world-first2"
    assert bench.first_steps(data, 5) is data and bench.first_steps(data, None) is data
    assert bench.first_steps(_Data(list("abc"), None, "raw"), 1).truth is None


def test_peak_rss_since_a_reset_sees_a_new_allocation():
    if not bench.reset_peak_rss():
        pytest.skip("this platform cannot reset the peak-RSS counter")
    before = bench.peak_rss_mb()
    block = np.ones(64 * 2**20 // 8)  # 64 MB, written
    assert block.nbytes == 64 * 2**20 and bench.peak_rss_mb() >= before + 50
