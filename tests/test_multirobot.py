"""Multi-robot submap SLAM on simulated worlds (submap_slam/estimators/multirobot.py), and the
robot-to-robot factor (submap_slam/fusion/multirobot.py) checked by hand."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest
from scipy.stats import chi2

from submap_slam.datasets.multirobot_sim import (
    MultiRobotWorldConfig,
    simulate_multirobot,
)
from submap_slam.fusion.multirobot import (
    MultiRobotGraph,
    robot_base_key,
    robot_detection_error,
    robot_detection_factor,
)
from submap_slam.geometry import compose
from submap_slam.multirobot import RobotDetections
from submap_slam.multirobot_runner import evaluate_multirobot, run_multirobot

FRAME_BOUND = chi2.ppf(0.999, 3)
"""χ²₃ bound on a recovered frame's error against its stated covariance."""


def _config(mode: str, detections: bool, maps: bool) -> dict:
    return {"front_end": {"covariances": False, "smooth_paths": False, "final_batch": False,
                          "relocalisation": {"enabled": False}, "local": {"association": {"mode": mode}}},
            "use_detections": detections, "use_maps": maps}


@pytest.fixture(scope="module")
def world():
    """Three robots on overlapping loops in a 60-landmark field (300 steps each)."""
    return simulate_multirobot(MultiRobotWorldConfig(n_steps=300), seed=1)


# ------------------------------------------------------------------ the factor, by hand


def test_robot_detection_residual_by_hand():
    # observer at (1, 0) facing +y (base at the origin, local pose (1, 0, π/2)); target at (1, 3):
    # 3 m straight ahead, bearing 0. Measured (2.5, 0.1): error (0.5, -0.1).
    base = np.zeros(3)
    e = robot_detection_error(base, base, np.array([1.0, 0.0, math.pi / 2]), np.array([1.0, 3.0, 0.0]),
                              np.array([2.5, 0.1]))
    np.testing.assert_allclose(e, [0.5, -0.1], atol=1e-12)
    # the target's base turned by π/2 about the origin moves it to (-3, 1): d = R(π/2)ᵀ(-4, 1) = (1, 4)
    e = robot_detection_error(base, np.array([0.0, 0.0, math.pi / 2]), np.array([1.0, 0.0, math.pi / 2]),
                              np.array([1.0, 3.0, 0.0]), np.array([0.0, 0.0]))
    np.testing.assert_allclose(e, [math.hypot(1, 4), math.atan2(4, 1)], atol=1e-12)


def test_robot_detection_jacobians_match_central_differences():
    rng = np.random.default_rng(0)
    bo, bt = np.array([1.0, -2.0, 0.7]), np.array([4.0, 1.0, -2.1])
    po, pt = np.array([0.5, 0.3, 0.2]), np.array([-1.0, 2.0, 0.4])
    z = np.array([3.0, 0.2])
    _, J_o, J_t, L_o, L_t = robot_detection_error(bo, bt, po, pt, z, want_jacobians=True)
    h = 1e-6
    for k in range(3):
        xi = np.zeros(3)
        xi[k] = h  # GTSAM's right perturbation B ⊕ ξ (first order)
        num_o = (robot_detection_error(compose(bo, xi), bt, po, pt, z)
                 - robot_detection_error(compose(bo, -xi), bt, po, pt, z)) / (2 * h)
        num_t = (robot_detection_error(bo, compose(bt, xi), po, pt, z)
                 - robot_detection_error(bo, compose(bt, -xi), po, pt, z)) / (2 * h)
        num_lo = (robot_detection_error(bo, bt, po + xi, pt, z) - robot_detection_error(bo, bt, po - xi, pt, z)) / (2 * h)
        num_lt = (robot_detection_error(bo, bt, po, pt + xi, z) - robot_detection_error(bo, bt, po, pt - xi, z)) / (2 * h)
        np.testing.assert_allclose(J_o[:, k], num_o, atol=1e-7)
        np.testing.assert_allclose(J_t[:, k], num_t, atol=1e-7)
        np.testing.assert_allclose(L_o[:, k], num_lo, atol=1e-7)
        np.testing.assert_allclose(L_t[:, k], num_lt, atol=1e-7)
    assert np.all(L_t[:, 2] == 0)  # the target's heading does not enter
    del rng


def test_robot_detection_factor_in_gtsam_gives_the_residual_and_whitening():
    import gtsam

    ko, kt = robot_base_key(0, 0), robot_base_key(1, 3)
    assert ko != kt
    cov = np.diag([0.2**2, 0.05**2])
    factor = robot_detection_factor(ko, kt, np.array([1.0, 0.0, math.pi / 2]), np.array([1.0, 3.0, 0.0]),
                                    np.array([2.5, 0.1]), cov)
    values = gtsam.Values()
    values.insert(ko, gtsam.Pose2(0, 0, 0))
    values.insert(kt, gtsam.Pose2(0, 0, 0))
    np.testing.assert_allclose(factor.unwhitenedError(values), [0.5, -0.1], atol=1e-12)
    # GTSAM's error is ½ eᵀ Σ⁻¹ e = ½ (0.5²/0.04 + 0.1²/0.0025) = ½ (6.25 + 4) = 5.125
    assert factor.error(values) == pytest.approx(5.125)


def test_graph_with_one_detection_pair_fixes_the_second_robot():
    """Two mutual detections at one time fix a robot's frame exactly: the solve puts it back
    from a wrong guess."""
    graph = MultiRobotGraph(np.zeros(3), np.zeros((3, 3)), solver="lm")
    truth = np.array([3.0, 1.0, 2.0])  # robot 1's start in the world
    graph.add_robot(1, truth + [0.5, -0.4, 0.3])
    zero, R = np.zeros(3), np.diag([0.01**2, 0.001**2])
    p0 = np.zeros(3)
    z01 = robot_detection_error(zero, truth, p0, p0, np.zeros(2))  # what robot 0 sees of robot 1
    z10 = robot_detection_error(truth, zero, p0, p0, np.zeros(2))
    graph.add_detection(0, 0, p0, np.zeros((3, 3)), 1, 0, p0, np.zeros((3, 3)), z01, R)
    graph.add_detection(1, 0, p0, np.zeros((3, 3)), 0, 0, p0, np.zeros((3, 3)), z10, R)
    graph.solve()
    np.testing.assert_allclose(graph.base(1, 0), truth, atol=1e-6)


def test_robot_detections_refuse_self_detection():
    with pytest.raises(ValueError, match="itself"):
        RobotDetections(np.zeros(1), np.zeros(1, np.int64), np.zeros(1, np.int64), np.ones(1), np.zeros(1))


# ------------------------------------------------------------------ whole runs


def _check_frames(metrics: dict, how: str) -> None:
    for name, row in metrics["robots"].items():
        assert row["anchored"], name
        if name == "robot1":
            continue
        assert row["anchor_how"] == how, name
        assert row["frame_nees"] <= FRAME_BOUND, (name, row["frame_error"], row["frame_sigma"])
        assert max(row["frame_sigma"][:2]) < 0.2  # a frame, not a guess


def test_known_ids_robots_anchored_by_detections_within_sigma(world):
    result = run_multirobot(world, _config("known", detections=True, maps=False))
    metrics = evaluate_multirobot(result, world)
    _check_frames(metrics, "detections")
    assert metrics["detection_factors"] > 0.9 * len(world.detections)  # gate drops few of consistent data
    assert metrics["merged"]["ate_world"] < 0.2


def test_withheld_ids_robots_anchored_by_ccda_within_sigma(world):
    result = run_multirobot(world, _config("nn", detections=False, maps=True))
    metrics = evaluate_multirobot(result, world)
    _check_frames(metrics, "map")
    merged = metrics["merged"]
    assert merged["ate_world"] < 0.2
    # one map: the true landmarks seen, each once (a missed cross-robot merge would add copies)
    assert merged["map_size"] <= merged["true_landmarks_seen"] + 3


def test_no_false_merge_under_aliasing():
    """A layout repeated twice 30 m apart. Robot 1 maps both copies first; robot 2 comes from
    afar and maps one of them only. With ids withheld and no detections, robot 2's map fits
    either copy of the global map: it must stay unanchored (docs/multirobot.md: a copy the
    global map does not hold yet cannot be told apart; that case is not this test)."""
    rng = np.random.default_rng(4)
    pattern = rng.uniform(-4, 4, (12, 2))
    landmarks = np.concatenate([pattern + [-15, 0], pattern + [15, 0]])
    routes = (((-20.0, -6.0), (22.0, -6.0), (22.0, 6.0), (-22.0, 6.0), (-22.0, -6.0), (-20.0, -6.0)),
              ((15.0, -50.0), (15.0, -7.0), (22.0, -7.0), (22.0, 7.0), (8.0, 7.0), (8.0, -7.0), (15.0, -7.0),
               (15.0, -50.0)))
    world = simulate_multirobot(MultiRobotWorldConfig(num_robots=2, landmarks=tuple(map(tuple, landmarks)),
                                                      routes=routes, n_steps=500), seed=0)
    result = run_multirobot(world, _config("nn", detections=False, maps=True))
    assert result.diagnostics.get("map_match_ambiguous", 0) >= 1
    assert not result.robots[1].anchored


def test_cli_run_multirobot_writes_one_trajectory_per_robot(tmp_path):
    from click.testing import CliRunner

    from submap_slam.cli import main
    from submap_slam.reporting.io import read_tum

    config = tmp_path / "mr.toml"
    config.write_text('[run]\ndataset = "msim:default"\nmethod = "multirobot"\n[dataset]\nn_steps = 150\nnum_robots = 2\n')
    out = tmp_path / "out"
    result = CliRunner().invoke(main, ["run", "--config", str(config), "--out", str(out), "--quiet"])
    assert result.exit_code == 0, result.output
    times, poses = read_tum(out / "robot2.tum")
    assert poses.shape == (151, 3) and times[0] == 0.0
    assert (out / "multirobot.png").stat().st_size > 0
    bad = CliRunner().invoke(main, ["run", "--dataset", "sim:toolbox", "--method", "multirobot", "--out",
                                    str(tmp_path / "bad")])
    assert bad.exit_code == 1 and "mrclam:DIR" in bad.output and "Traceback" not in bad.output


# ------------------------------------------------------------------ the MRCLAM multi-robot loader


def _write_mrclam(folder):
    """A hand-written two-robot MRCLAM folder: 0.2 s at 50 Hz, robot 1 sees robot 2 (barcode 14)
    at 0.1 s and a landmark at 0.06 s; robot 2 sees robot 1 (barcode 5) at 0.14 s."""
    folder.mkdir()
    (folder / "Barcodes.dat").write_text("1 5\n2 14\n3 41\n4 32\n5 23\n6 27\n")
    (folder / "Landmark_Groundtruth.dat").write_text("# subject x y sx sy\n6 1.0 2.0 0.001 0.001\n")
    times = [0.02 * i for i in range(11)]
    for robot, y in ((1, 0.0), (2, 1.0)):
        (folder / f"Robot{robot}_Odometry.dat").write_text("".join(f"{t:.2f} 0.5 0.0\n" for t in times))
        (folder / f"Robot{robot}_Groundtruth.dat").write_text("".join(f"{t:.2f} {0.5 * t:.3f} {y} 0.0\n" for t in times))
    (folder / "Robot1_Measurement.dat").write_text("0.06 27 2.0 1.0\n0.10 14 1.0 1.5\n")
    (folder / "Robot2_Measurement.dat").write_text("0.14 5 1.0 -1.5\n")


def test_mrclam_multi_keeps_robot_detections_on_one_clock(tmp_path):
    from submap_slam.multirobot_runner import load_multirobot

    _write_mrclam(tmp_path / "mr")
    data = load_multirobot(f"mrclam:{tmp_path / 'mr'}", options={"robots": (1, 2), "check_landmark_truth": False})
    assert data.robot_names == ["robot1", "robot2"]
    det = data.detections
    np.testing.assert_allclose(det.time, [0.10, 0.14])
    assert det.observer.tolist() == [0, 1] and det.target.tolist() == [1, 0]
    np.testing.assert_allclose(det.z, [[1.0, 1.5], [1.0, -1.5]])
    # the landmark detection stays in robot 1's steps, the robot detections do not
    ids = np.concatenate([s.observations.landmark_id for s in data.robots[0].steps])
    assert ids.tolist() == [6]


def test_mrclam_multi_refuses_a_robot_number_and_bad_robot_lists(tmp_path):
    from submap_slam.multirobot_runner import load_multirobot

    _write_mrclam(tmp_path / "mr")
    with pytest.raises(ValueError, match="no #N"):
        load_multirobot(f"mrclam:{tmp_path / 'mr'}#1")
    with pytest.raises(ValueError, match="robots"):
        load_multirobot(f"mrclam:{tmp_path / 'mr'}", options={"robots": (1, 1)})


def test_robot_detection_factor_with_zero_local_poses_is_gtsams_bearing_range_factor():
    """An independent implementation: GTSAM's BearingRangeFactorPose2 (bearing, range order)."""
    import gtsam

    rng = np.random.default_rng(3)
    ko, kt = robot_base_key(0, 1), robot_base_key(2, 5)
    z, R = np.array([2.0, 0.4]), np.diag([0.1**2, 0.02**2])
    ours = robot_detection_factor(ko, kt, np.zeros(3), np.zeros(3), z, R)
    theirs = gtsam.BearingRangeFactorPose2(ko, kt, gtsam.Rot2(z[1]), z[0], gtsam.noiseModel.Diagonal.Sigmas([0.02, 0.1]))
    for _ in range(5):
        values = gtsam.Values()
        values.insert(ko, gtsam.Pose2(*rng.normal(size=3)))
        values.insert(kt, gtsam.Pose2(*rng.normal(size=3)))
        assert ours.error(values) == pytest.approx(theirs.error(values), rel=1e-9)
        np.testing.assert_allclose(ours.linearize(values).information(), theirs.linearize(values).information(),
                                   rtol=1e-6, atol=1e-8)


# ------------------------------------------------------------------ front ends in parallel


class _Messages(list):
    """A worker's message queue, in this process."""

    put = list.append


def _replayed_fronts(world, config: dict, chunk: int):
    """Each robot's front end run to the end here (the worker's loop), then replayed from its messages."""
    from submap_slam.estimators.base import EstimatorSetup
    from submap_slam.estimators.multirobot import MultiRobotConfig
    from submap_slam.estimators.multirobot_fronts import (
        ReplayedFrontEnd,
        _front_end_worker,
        own_frame_setups,
    )

    cfg = MultiRobotConfig.model_validate(config)
    setups = own_frame_setups([EstimatorSetup.from_dataset(d) for d in world.robots])
    fronts = []
    for r, (setup, data) in enumerate(zip(setups, world.robots)):
        out = _Messages()
        _front_end_worker(r, setup, cfg.front_end, list(data.steps), not cfg.known, out, chunk, 1)
        fronts.append(ReplayedFrontEnd(r, iter(out).__next__, cfg.known))
    return cfg, fronts


def _assert_same_run(a, b) -> None:
    for ta, tb in zip(a.robots, b.robots, strict=True):
        assert ta.anchored == tb.anchored and (ta.anchor is None) == (tb.anchor is None), ta.name
        if ta.anchor is not None:
            assert (ta.anchor.how, ta.anchor.time, ta.anchor.partner) == (tb.anchor.how, tb.anchor.time, tb.anchor.partner)
            np.testing.assert_array_equal(ta.anchor.frame, tb.anchor.frame)
        np.testing.assert_array_equal(ta.poses, tb.poses)
        np.testing.assert_array_equal(ta.pose_covs, tb.pose_covs)
        np.testing.assert_array_equal(ta.frame, tb.frame)
    np.testing.assert_array_equal(a.landmarks.labels, b.landmarks.labels)
    np.testing.assert_array_equal(a.landmarks.xy, b.landmarks.xy)
    np.testing.assert_array_equal(a.landmark_truth_ids, b.landmark_truth_ids)
    np.testing.assert_array_equal(a.detection_edges, b.detection_edges)
    assert a.diagnostics == b.diagnostics


def test_replayed_front_ends_give_the_live_run_bit_for_bit():
    """Withheld ids, detections and maps (anchoring by both, cross-robot and front-end merges):
    the estimator over front ends replayed from their messages (small chunks: snapshots and
    chunk ends interleave) is the estimator over the live front ends."""
    from threadpoolctl import threadpool_limits

    from submap_slam.multirobot_runner import _run

    world = simulate_multirobot(MultiRobotWorldConfig(n_steps=150), seed=1)
    config = _config("nn", detections=True, maps=True)
    live = run_multirobot(world, config)  # one BLAS thread, as below: BLAS threads change the last bits
    assert {t.anchor.how for t in live.robots} == {"start", "detections", "map"}
    assert live.diagnostics.get("cross_robot_merges", 0) > 0 and live.diagnostics.get("front_end_merges", 0) > 0
    cfg, fronts = _replayed_fronts(world, config, chunk=7)
    with threadpool_limits(limits=1, user_api="blas"):
        replayed = _run(world, cfg, fronts, 0.0)
    _assert_same_run(live, replayed)


def test_front_ends_in_processes_give_the_sequential_run():
    world = simulate_multirobot(MultiRobotWorldConfig(num_robots=2, n_steps=200), seed=0)
    config = _config("known", detections=True, maps=True)
    sequential = run_multirobot(world, config)
    assert sequential.robots[1].anchored
    _assert_same_run(sequential, run_multirobot(world, {**config, "parallel_front_ends": True}))


def test_a_replay_out_of_step_with_its_stream_is_refused():
    world = simulate_multirobot(MultiRobotWorldConfig(num_robots=2, n_steps=20), seed=0)
    cfg, fronts = _replayed_fronts(world, _config("known", detections=True, maps=True), chunk=50)
    step = world.robots[1].steps[0]
    fronts[1].process(step)
    with pytest.raises(RuntimeError, match="robot 1's front end: step 1 is at"):
        fronts[1].process(step)  # step 0 again


def test_a_failing_front_end_process_is_named():
    from submap_slam.estimators.base import EstimatorSetup
    from submap_slam.estimators.multirobot_fronts import FrontEndProcesses
    from submap_slam.estimators.submap import SubmapConfig

    world = simulate_multirobot(MultiRobotWorldConfig(num_robots=1, n_steps=5), seed=0)
    setup = EstimatorSetup.from_dataset(world.robots[0])
    with pytest.raises(RuntimeError, match="robot 0's front end failed"):
        with FrontEndProcesses([setup], SubmapConfig(), [[None]], hide_ids=True) as workers:
            workers.fronts[0].process(world.robots[0].steps[0])


def test_the_divergence_guard_passes_a_consistent_run_and_flags_understated_noise(world):
    """The global solve's χ² against its quantile (submap_slam/evaluation/health.py): the
    simulated world at its own noise passes; the same data with every robot's landmark σ stated
    30× too small (χ² about 900× its dof) is flagged, with a warning."""
    config = _config("known", detections=True, maps=False)
    fine = run_multirobot(world, config).diagnostics["health"]
    assert not fine["flagged"] and fine["chi_square"]["chi2"] < 2.0 * fine["chi_square"]["dof"]
    robots = [replace(d, sensor=replace(d.sensor, sigma_range=d.sensor.sigma_range / 30,
                                        sigma_bearing=d.sensor.sigma_bearing / 30)) for d in world.robots]
    with pytest.warns(RuntimeWarning, match="multirobot on"):
        bad = run_multirobot(replace(world, robots=robots), config).diagnostics["health"]
    assert bad["flagged"]
