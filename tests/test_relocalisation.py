"""Submap SLAM after a kidnap: noticing it, breaking the chain there, and putting the map back
together with a loop closure found without a pose prior (submap_slam.estimators.submap.relocalisation)."""

from __future__ import annotations

import math
import warnings

import gtsam
import numpy as np
import pytest

from submap_slam.datasets import ToolboxWorldConfig, load_dataset, simulate
from submap_slam.estimators.submap.relocalisation import (
    BREAK_SIGMAS,
    RelocalisationConfig,
    cusum_threshold,
    scan_log_likelihood_ratio,
)
from submap_slam.evaluation import evaluate
from submap_slam.fusion.graph import IncrementalGraph
from submap_slam.runner import run

NN = {"local": {"association": {"mode": "nn"}}}
KIDNAP_STEP = 449  # a quarter of the corridor world's run


def _corridor(seed: int, kidnap: bool):
    return load_dataset("sim:corridor", seed, {"kidnap_at_step": KIDNAP_STEP} if kidnap else {})


@pytest.mark.parametrize("seed", [0, 3])
@pytest.mark.parametrize("fusion", ["joint", "pose_graph"])
def test_a_kidnapped_run_is_put_back_together(seed, fusion):
    """Carried 5 m and turned 90° without the odometry knowing: the map after the kidnap is
    found again in the map before it, and the run is as accurate as without the kidnap."""
    config = {**NN, "fusion": fusion}
    clean_data = _corridor(seed, kidnap=False)
    clean = run("submap", clean_data, config)
    data = _corridor(seed, kidnap=True)
    result = run("submap", data, config)
    d = result.diagnostics
    assert d["kidnaps_detected"] == 1 and d["relocalisations"] == 1
    # the break is where the kidnap was: a submap begins within three scans (two steps each) of it
    assert np.any((d["submap_first_poses"] > KIDNAP_STEP) & (d["submap_first_poses"] <= KIDNAP_STEP + 8))
    scores, clean_scores = evaluate(result, data), evaluate(clean, clean_data)
    assert scores["ate"] < 2.0 * clean_scores["ate"] + 0.01
    assert abs(len(result.landmarks) - len(clean.landmarks)) <= 5  # one map, not two copies
    assert d["loop_accepted"] >= 0.7 * clean.diagnostics["loop_accepted"]


def test_without_relocalisation_the_kidnap_leaves_two_maps():
    """The same run with the watch disabled: what the test above guards against."""
    data = _corridor(0, kidnap=True)
    result = run("submap", data, {**NN, "relocalisation": {"enabled": False}})
    assert "kidnaps_detected" not in result.diagnostics
    assert evaluate(result, data)["ate"] > 5.0
    assert len(result.landmarks) > 1.3 * len(run("submap", _corridor(0, kidnap=False), NN).landmarks)


@pytest.mark.parametrize(
    "dataset, closing",
    [
        (lambda: _corridor(1, kidnap=False), {"max_landmarks": 12}),
        (lambda: simulate(ToolboxWorldConfig(loops=2), seed=3), {"max_landmarks": 12}),
        (lambda: load_dataset("sim:dense", 0, {"dt": 0.2, "observe_every": 2}), {"max_landmarks": 12}),
        (lambda: load_dataset("sim:aliased", 0, {"dt": 0.2, "observe_every": 2}), {"max_landmarks": 12}),
        (lambda: load_dataset("sim:corridor", 2, {"sensor": {"clutter_rate": 3.0, "p_detect": 0.7}}), {}),
        (lambda: load_dataset("sim:toolbox", 4, {"sensor": {"p_detect": 0.6, "clutter_rate": 1.0,
                                                            "field_of_view": math.pi}}), {}),
    ],
    ids=["corridor", "toolbox", "dense", "aliased", "corridor-clutter-pd0.7", "toolbox-halfview-pd0.6-clutter"],
)
def test_no_kidnap_is_seen_where_there_is_none(dataset, closing):
    """Worlds without a kidnap, with missed detections, clutter and a half field of view: the
    statistic stays below its threshold (h = ln 10⁵) all the run."""
    data = dataset()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        result = run("submap", data, {**NN, "closing": closing})
    d = result.diagnostics
    assert d.get("kidnaps_detected", 0) == 0
    assert d["kidnap_threshold"] == pytest.approx(math.log(1e5))
    assert d["kidnap_statistic_max"] < d["kidnap_threshold"]


def test_a_scan_log_likelihood_ratio_by_hand():
    """Two landmarks: one seen (π = 0.9, q = 0.1), one missed (π = 0.5, q = 0.2)."""
    seen = math.log(0.1 / (0.1 + 0.9 * (1 - 0.1)))  # log q − log(q + π(1 − q)) = log(0.1 / 0.91)
    missed = -math.log(1 - 0.5)  # −log(1 − π)
    total = seen + missed  # −1.5152
    llr = scan_log_likelihood_ratio(np.array([True, False]), np.array([0.9, 0.5]), np.array([0.1, 0.2]), 0.05)
    assert llr == pytest.approx(-math.log(0.05 + 0.95 * math.exp(-total)))
    assert llr == pytest.approx(-1.4754, abs=1e-4)
    # a scan that misses everything it should have seen adds at most −ln ε
    everything = scan_log_likelihood_ratio(np.zeros(20, bool), np.full(20, 0.99), np.full(20, 0.01), 0.05)
    assert -math.log(0.05) - 1e-3 < everything <= -math.log(0.05)
    # nothing expected, nothing learnt
    assert scan_log_likelihood_ratio(np.zeros(3, bool), np.zeros(3), np.zeros(3), 0.05) == pytest.approx(0.0)


def test_the_threshold_bounds_the_false_alarms():
    """h = ln(1 / rate); a CUSUM of the scan ratios with threshold h raises a false alarm within
    T scans with probability at most T e^{−h} (each start is a test whose ratio is a martingale
    under H0: Ville), and a lost robot is declared within a few scans."""
    assert RelocalisationConfig(false_alarm_rate=1e-5).threshold == pytest.approx(math.log(1e5))
    with pytest.raises(ValueError, match="false_alarm_rate"):
        cusum_threshold(0.0)
    pi, q, eps = np.array([0.9, 0.6, 0.3]), np.array([0.02, 0.05, 0.1]), 0.05
    patterns = np.array([[(m >> i) & 1 for i in range(3)] for m in range(8)], dtype=bool)
    llr = np.array([scan_log_likelihood_ratio(p, pi, q, eps) for p in patterns])

    def probability(seen_p):  # of each pattern, landmarks independent
        return np.prod(np.where(patterns, seen_p, 1 - seen_p), axis=1)

    p1 = probability(q)
    p0 = (1 - eps) * probability(q + pi * (1 - q)) + eps * p1  # H0: with probability ε a blind scan
    rng = np.random.default_rng(0)
    h, scans, chains = math.log(1000.0), 100, 4000

    def alarms(p):
        draws = llr[rng.choice(8, size=(chains, scans), p=p)]
        S, fired, first = np.zeros(chains), np.zeros(chains, bool), np.full(chains, scans)
        for k in range(scans):
            S = np.maximum(0.0, S + draws[:, k])
            new = (S > h) & ~fired
            first[new], fired = k + 1, fired | new
        return fired, first

    fired, _ = alarms(p0)
    assert fired.mean() <= scans * math.exp(-h)  # ≤ 0.1
    fired, first = alarms(p1)
    assert fired.all() and np.median(first) <= 4  # at most −ln ε = 3.0 a scan: h = 6.9 takes 3


def test_with_landmark_ids_nothing_is_watched():
    """Known association takes any jump as an innovation: the detector is not armed."""
    result = run("submap", _corridor(0, kidnap=True), {"local": {"association": {"mode": "known"}}})
    assert "kidnaps_detected" not in result.diagnostics


def test_a_moved_estimate_is_solved_from_its_new_place():
    """reset_estimate queues the move; the next update (iSAM2 rebuilt) starts from there.

    Two poses linked only by a factor of the break's width: a solve right after the move would
    pull the second pose back to the link's mean. With a new constraint added before the
    update, the solution is where the constraint puts it."""
    graph = IncrementalGraph("isam2")
    tight = gtsam.noiseModel.Isotropic.Sigma(3, 1e-3)
    graph.add(gtsam.PriorFactorPose2(0, gtsam.Pose2(), tight))
    graph.insert(0, gtsam.Pose2())
    graph.add(gtsam.BetweenFactorPose2(0, 1, gtsam.Pose2(10.0, 0.0, 0.0), gtsam.noiseModel.Diagonal.Sigmas(np.array(BREAK_SIGMAS))))
    graph.insert(1, gtsam.Pose2(10.0, 0.0, 0.0))
    graph.update()
    graph.reset_estimate({1: gtsam.Pose2(3.0, 4.0, 1.5)})
    assert graph.estimate.atPose2(1).equals(gtsam.Pose2(3.0, 4.0, 1.5), 1e-12)  # moved, not yet solved
    graph.add(gtsam.PriorFactorPose2(1, gtsam.Pose2(3.0, 4.1, 1.5), tight))
    graph.update()
    assert graph.estimate.atPose2(1).equals(gtsam.Pose2(3.0, 4.1, 1.5), 1e-4)
