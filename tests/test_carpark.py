"""The car-park loader (submap_slam.datasets.carpark) on the real log, on broken files, and the
whole chain raw scans → detections → SLAM → scores, through the library and the command line."""

from __future__ import annotations

import json
import math

import matplotlib.pyplot as plt
import numpy as np
import pytest
import scipy.io
from click.testing import CliRunner

from submap_slam.cli import main
from submap_slam.datasets import load_dataset
from submap_slam.datasets.carpark import (
    BEAM_ANGLES,
    CarparkDataset,
    read_carpark,
    score_beacons,
)
from submap_slam.datasets.parsing import DataFileError
from submap_slam.evaluation import evaluate
from submap_slam.evaluation.metrics import reference_ate
from submap_slam.reporting.plot import plot_results
from submap_slam.runner import run


@pytest.fixture(scope="module")
def carpark(datasets_dir) -> CarparkDataset:
    return load_dataset(f"carpark:{datasets_dir / 'carpark'}")


def test_the_real_log_is_read_whole(datasets_dir):
    log = read_carpark(datasets_dir / "carpark")
    assert log.ranges.shape == (586, 361) and log.intensity.shape == (586, 361)
    assert len(log.control_times) == 5001 and len(log.gps_times) == 626 and log.beacons.shape == (15, 2)
    assert BEAM_ANGLES[0] == pytest.approx(-math.pi / 2) and BEAM_ANGLES[180] == pytest.approx(0.0)


def test_the_dataset_has_reflector_detections_gps_and_beacons(carpark):
    assert isinstance(carpark, CarparkDataset) and carpark.name == "carpark"
    assert carpark.beacons.shape == (15, 2) and len(carpark.reference.times) == 626
    obs = [s.observations for s in carpark.steps if len(s.observations)]
    ranges = np.concatenate([o.range for o in obs])
    bearings = np.concatenate([o.bearing for o in obs])
    # the public filter's reflector detector finds 1-5 beacons per scan, within 30 m, in the half plane ahead
    assert 500 <= len(obs) <= 586 and max(len(o) for o in obs) <= 8
    assert ranges.max() < 30.0 and np.all(np.abs(bearings) <= math.pi / 2)
    assert all(np.all(o.landmark_id == -1) for o in obs)
    assert len(carpark.scan_lines) == len(carpark.scan_times) and sum(len(l) for l in carpark.scan_lines) > 500


@pytest.fixture(scope="module")
def ekf_nn(carpark):
    return run("ekf", carpark, {"association": {"mode": "nn"}})


def test_ekf_nn_maps_the_beacons(carpark, ekf_nn):
    """Measured at the defaults (docs/features.md): 15 of 15 beacons within 0.11 m after the
    map's own alignment, the path 0.77 m RMS from the GPS; the bounds leave room."""
    result = ekf_nn
    gps = reference_ate(result.times, result.poses, carpark.reference.times, carpark.reference.xy)
    score = score_beacons(result.landmarks.xy, carpark.beacons, gps.alignment)
    assert score["matched"] >= 14 and score["rms_aligned"] < 0.2
    assert evaluate(result, carpark)["ate_reference"] < 1.2


def test_the_map_figure_draws_the_walls_and_the_beacons(carpark, ekf_nn):
    from matplotlib.collections import LineCollection, PathCollection

    fig = plot_results(carpark, [ekf_nn])
    ax = fig.axes[0]
    walls = [c for c in ax.collections if isinstance(c, LineCollection)]
    assert any(len(c.get_segments()) == sum(len(lines) for lines in carpark.scan_lines) for c in walls)
    stars = [c for c in ax.collections if isinstance(c, PathCollection) and c.get_label() == "surveyed beacons"]
    assert len(stars) == 1
    np.testing.assert_allclose(stars[0].get_offsets(), carpark.beacons)
    plt.close(fig)


def test_score_beacons_by_hand():
    beacons = np.array([[0.0, 0.0], [10.0, 0.0], [0.0, 10.0], [20.0, 20.0]])
    # the map in a frame turned by -90° (x, y) -> (y, -x); beacon 1 mapped 0.3 m off; one stray landmark
    est = np.array([[0.0, 0.0], [0.0, -10.3], [10.0, 0.0], [20.0, -20.0], [50.0, 50.0]])
    quarter = np.array([0.0, 0.0, math.pi / 2])  # turns the map back onto the beacons
    score = score_beacons(est, beacons, quarter, gate=1.0)
    assert score["matched"] == 4 and score["landmarks"] == 5
    assert score["rms_gps_aligned"] == pytest.approx(math.sqrt(0.3**2 / 4))
    assert score["rms_aligned"] < score["rms_gps_aligned"] and score["median_aligned"] <= score["rms_aligned"]
    assert score_beacons(est, beacons, np.zeros(3), gate=1.0)["matched"] < 4


def _write_log(folder, **override):
    folder.mkdir()
    m, n, g = 4, 6, 5
    variables = dict(
        Laser=np.full((m, 361), 81.91), Intensity=np.zeros((m, 361)), TimeLaser=np.arange(m) * 0.2 + 0.1,
        Velocity=np.ones(n), Steering=np.zeros(n), Time_VS=np.arange(n) * 0.2,
        GPSLon=np.zeros(g), GPSLat=np.zeros(g), TimeGPS=np.arange(g) * 0.2,
    )
    variables.update(override)
    scipy.io.savemat(folder / "data_set.mat", {k: v for k, v in variables.items() if v is not None})
    scipy.io.savemat(folder / "beac_juan3.mat", {"estbeac": np.zeros((15, 2))})
    return folder


def test_a_small_hand_written_log_loads(tmp_path):
    laser, intensity = np.full((4, 361), 81.91), np.zeros((4, 361))
    laser[2, 178:183], intensity[2, 178:183] = 5.0, 8192  # one reflector straight ahead, 5 m
    folder = _write_log(tmp_path / "cp", Laser=laser, Intensity=intensity)
    ds = load_dataset(f"carpark:{folder}", options={"lines": None})
    obs = [s.observations for s in ds.steps if len(s.observations)]
    assert len(obs) == 1 and obs[0].range[0] == pytest.approx(5.0) and obs[0].bearing[0] == pytest.approx(0.0)
    assert ds.steps[-1].time == pytest.approx(1.0) and ds.scan_lines == ()


@pytest.mark.parametrize(
    "override, message",
    [
        ({"Laser": None}, "variable 'Laser' is missing"),
        ({"Laser": np.zeros((4, 360))}, "variable 'Laser' is float64 of shape \\(4, 360\\)"),
        ({"Laser": np.full((4, 361), -1.0)}, "variable 'Laser': negative range"),
        ({"TimeLaser": np.array([0.1, 0.3, 0.2, 0.4])}, "variable 'TimeLaser': sample 2"),
        ({"Velocity": np.ones(5)}, "variable 'Velocity'"),
        ({"GPSLat": np.array([0.0, np.nan, 0, 0, 0])}, "variable 'GPSLat' has a non-finite value"),
    ],
)
def test_bad_logs_name_the_file_and_variable(tmp_path, override, message):
    folder = _write_log(tmp_path / "cp", **override)
    with pytest.raises(DataFileError, match=message) as err:
        read_carpark(folder)
    assert "data_set.mat" in str(err.value)


def test_a_bad_option_names_the_field(datasets_dir):
    with pytest.raises(ValueError, match="extractor"):
        load_dataset(f"carpark:{datasets_dir / 'carpark'}", options={"extractor": "walls"})


def test_the_command_line_runs_the_carpark(datasets_dir, tmp_path, monkeypatch):
    monkeypatch.setenv("SUBMAP_SLAM_DATA", str(datasets_dir))
    out = tmp_path / "out"
    result = CliRunner().invoke(main, ["run", "--dataset", "carpark", "--method", "ekf", "--association", "nn",
                                       "--no-plot", "--quiet", "--out", str(out)])
    assert result.exit_code == 0, result.output
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["dataset"] == "carpark" and metrics["ate_reference"] < 1.2
