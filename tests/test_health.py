"""The divergence guard (submap_slam/evaluation/health.py): the χ² test of the final solve, the
duplicate test of the map, their verdict in the result, metrics.json and one warning line."""

import json
import math
import warnings

import gtsam
import numpy as np
import pytest
from click.testing import CliRunner

import submap_slam.runner
from submap_slam.cli import main
from submap_slam.datasets import load_dataset
from submap_slam.evaluation import health
from submap_slam.evaluation.health import check_health, chi_square_check, duplicate_check
from submap_slam.fusion.graph import IncrementalGraph
from submap_slam.runner import run

# χ²₂ has CDF 1 − exp(−x/2): its 1 − 10⁻⁶ quantile is 2 ln 10⁶
Q2 = 2 * math.log(1e6)


def test_the_chi_square_bound_is_the_quantile_with_the_noise_scaled():
    assert health.CONFIDENCE == 1 - 1e-6 and health.NOISE_SCALE == 10
    check = chi_square_check(2000.0, 2, "global solve")
    assert check.quantile == pytest.approx(Q2)
    assert check.threshold == pytest.approx(100 * Q2)  # 2763.1
    assert not check.flagged and check.ratio == 1000
    assert chi_square_check(2800.0, 2, "global solve").flagged
    strict = chi_square_check(28.0, 2, "NIS", noise_scale=1.0)
    assert strict.flagged and strict.threshold == pytest.approx(27.631, abs=1e-3)
    assert chi_square_check(27.0, 2, "NIS", noise_scale=1.0).flagged is False
    assert chi_square_check(5.0, 0, "global solve") is None  # nothing to test


def test_a_graphs_chi_square_and_degrees_of_freedom_by_hand():
    graph = IncrementalGraph("lm")
    unit2, unit3 = gtsam.noiseModel.Unit.Create(2), gtsam.noiseModel.Unit.Create(3)
    graph.add(gtsam.PriorFactorPose2(0, gtsam.Pose2(0, 0, 0), unit3))
    graph.insert(0, gtsam.Pose2(1, 0, 0))
    assert graph.chi_square() == pytest.approx((1.0, 0))  # residual (1, 0, 0): χ² 1; 3 residuals, 3 unknowns
    graph.add(gtsam.PriorFactorPoint2(1, np.array([0.0, 0.0]), unit2))
    graph.add(gtsam.PriorFactorPoint2(1, np.array([2.0, 0.0]), unit2))
    graph.insert(1, np.array([1.0, 0.0]))
    chi2_value, dof = graph.chi_square()
    assert chi2_value == pytest.approx(3.0) and dof == 3 + 2 + 2 - 3 - 2


def _grid(n=10, spacing=5.0, sigma=0.3):
    xy = np.stack(np.meshgrid(np.arange(n) * spacing, np.arange(n) * spacing), -1).reshape(-1, 2)
    return np.arange(len(xy)), xy, np.tile(sigma**2 * np.eye(2), (len(xy), 1, 1))


def test_a_clean_map_is_not_flagged_and_injected_duplicates_are():
    assert health.DUPLICATE_SHARE == 0.25
    labels, xy, cov = _grid()
    clean = duplicate_check(labels, xy, cov)
    assert (clean.landmarks, clean.pairs, clean.redundant, clean.flagged) == (100, 0, 0, False)
    # 40 landmarks mapped twice, 0.1 m apart (d² = 0.01 / 0.18 against a gate of 5.99): 40 / 140 > 25 %
    copies = np.arange(40)
    dup = duplicate_check(np.arange(140), np.vstack([xy, xy[copies] + [0.1, 0.0]]), np.vstack([cov, cov[copies]]))
    assert (dup.pairs, dup.redundant) == (40, 40)
    assert dup.share == pytest.approx(40 / 140) and dup.flagged
    # 30 duplicates: 30 / 130 is under the bound
    few = duplicate_check(np.arange(130), np.vstack([xy, xy[:30] + [0.1, 0.0]]), np.vstack([cov, cov[:30]]))
    assert few.redundant == 30 and not few.flagged


def test_a_cluster_of_three_copies_counts_two_redundant():
    labels, xy, cov = _grid()
    extra = xy[[0, 0]] + [[0.1, 0.0], [0.0, 0.1]]
    check = duplicate_check(np.arange(102), np.vstack([xy, extra]), np.vstack([cov, cov[:2]]))
    assert check.pairs == 3 and check.redundant == 2


def test_the_cross_covariance_tells_correlated_neighbours_apart():
    """Two landmarks 1 m apart, σ 1 m each: alike without their cross-covariance (d² = 1/2),
    distinct with a correlation of 0.95 (difference covariance 0.1 I: d² = 10 > 5.99)."""
    xy, cov = np.array([[0.0, 0.0], [1.0, 0.0]]), np.tile(np.eye(2), (2, 1, 1))
    alone = duplicate_check(np.array([7, 9]), xy, cov)
    assert alone.pairs == 1 and alone.with_cross_covariances == 0
    known = duplicate_check(np.array([7, 9]), xy, cov, np.array([[9, 7]]), np.array([0.95 * np.eye(2)]))
    assert known.pairs == 0 and known.with_cross_covariances == 1


def test_landmarks_without_a_covariance_are_left_out():
    labels, xy, cov = _grid(n=2)
    cov[0] = np.nan
    assert duplicate_check(labels, xy, cov).landmarks == 3
    assert duplicate_check(labels[:2], xy[:2], cov[:2]) is None


def test_a_diverged_solve_is_flagged_with_what_to_try():
    labels, xy, cov = _grid(n=3)
    verdict = check_health({"final_error": 1e6, "dof": 10}, labels, xy, cov, "nn")
    assert verdict.flagged and verdict.chi_square.chi2 == 2e6 and not verdict.duplicates.flagged
    message = verdict.message("submap", "nn")
    assert "diverged" in message and "known association" in message and "jcbb" in message
    assert "relocalisation off" in message and "\n" not in message
    assert "jcbb" not in verdict.message("ekf", "jcbb")
    out = verdict.as_dict()
    assert out["flagged"] and out["chi_square"]["flagged"] and out["chi_square"]["ratio"] == 2e5
    json.dumps(out)  # JSON-able
    assert check_health({"final_error": 1.0, "dof": 10}, labels, xy, cov, "nn").message("submap", "nn") is None


def test_the_map_test_runs_only_without_ids():
    labels, xy, cov = _grid(n=2)
    xy[1], xy[3] = xy[0], xy[2]  # two pairs of landmarks on top of each other: half the map redundant
    assert check_health({}, labels, xy, cov, "jcbb").duplicates.flagged
    assert check_health({}, labels, xy, cov, "known").duplicates is None
    assert check_health({}, labels, xy, cov, None).duplicates is None  # a method that only uses ids
    assert check_health({}, labels, xy, cov, "nn").chi_square is None  # no statistic reported


@pytest.mark.parametrize("method, config, source", [
    ("submap", {"local": {"association": {"mode": "known"}}}, "global solve"),
    ("submap", {"local": {"association": {"mode": "nn"}}}, "global solve"),
    ("ekf", {"association": {"mode": "nn"}}, "NIS"),
    ("batch", {}, "global solve"),
])
def test_good_runs_of_a_simulated_world_are_not_flagged(method, config, source):
    dataset = load_dataset("sim:toolbox", 0)
    with warnings.catch_warnings():
        warnings.simplefilter("error", RuntimeWarning)
        result = run(method, dataset, config)
    verdict = result.diagnostics["health"]
    assert verdict["flagged"] is False and verdict["message"] is None
    c, d = verdict["chi_square"], verdict["duplicates"]
    assert c["source"] == source and 0.5 < c["ratio"] < 2  # the simulator's noise is the model's
    if source == "NIS":
        assert c["chi2"] == pytest.approx(result.diagnostics["nis"].sum())
        assert c["dof"] == result.diagnostics["nis_dof"].sum()
    else:
        assert c["chi2"] == pytest.approx(2 * result.diagnostics["final_error"])
    if result.association in (None, "known"):
        assert d is None
    else:  # the filter's and the submap graph's cross-covariances are used
        assert d["landmarks"] == len(result.landmarks) and d["redundant"] == 0 and d["with_cross_covariances"] > 0


def test_the_cli_writes_the_verdict_and_one_warning_line(tmp_path, monkeypatch):
    cli = CliRunner()
    args = ["run", "--dataset", "sim:toolbox", "--method", "submap", "--association", "known", "--quiet", "--no-plot"]
    result = cli.invoke(main, [*args, "--out", str(tmp_path / "good")])
    assert result.exit_code == 0 and result.stderr == "", result.output
    written = json.loads((tmp_path / "good" / "metrics.json").read_text())
    assert written["health"]["flagged"] is False and written["health"]["chi_square"]["dof"] > 0

    real = submap_slam.runner.check_health

    def diverged(diagnostics, *landmarks):  # the same run, as if its solve had ended 10⁶ times worse
        return real({**diagnostics, "final_error": 1e6 * diagnostics["final_error"]}, *landmarks)

    monkeypatch.setattr(submap_slam.runner, "check_health", diverged)
    result = cli.invoke(main, [*args, "--out", str(tmp_path / "bad")])
    assert result.exit_code == 0, result.output
    lines = result.stderr.splitlines()
    assert len(lines) == 1 and lines[0].startswith("warning: submap on toolbox"), lines
    assert "diverged" in lines[0] and "Try:" in lines[0]
    written = json.loads((tmp_path / "bad" / "metrics.json").read_text())
    assert written["health"]["flagged"] is True and written["health"]["chi_square"]["flagged"] is True
    assert written["health"]["message"] in lines[0]
