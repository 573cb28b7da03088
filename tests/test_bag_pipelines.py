"""Bags end to end: sim record -> slam --bag (the direct run's ATE), grid --bag, evaluate --bag (GNSS)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from visnav.datasets.bags import BagSource
from visnav.datasets.objects import load_object_database
from visnav.pipelines.record import objects_folder_for, record_living_room
from visnav.pipelines.slam import slam_on_living_room
from visnav.sensors import SensorSource


@pytest.fixture(autouse=True)
def _extras(require_extra):
    """These tests need the optional extras: skipped without them, failed under VISNAV_REQUIRE_DATA=1."""
    require_extra("rosbags", "bags")
    require_extra("foxglove", "bags")
    require_extra("mcap", "bags")


SHORT = {"seed": 0, "laps": 1, "camera_rate_hz": 2.0}


class _Proc:
    def __init__(self, returncode: int, stderr: str) -> None:
        self.returncode, self.stderr = returncode, stderr


@pytest.fixture
def cli(capsys):
    """Run ``visnav ARGS`` in this process (as the console script does); returns code and stderr."""
    from visnav.cli import main

    def run(*args: str) -> _Proc:
        capsys.readouterr()
        try:
            main(list(args))
            code = 0
        except SystemExit as exc:
            code = int(exc.code or 0)
        return _Proc(code, capsys.readouterr().err)

    return run


def _source(path) -> BagSource:
    return BagSource(
        path, image_topic="/camera/image_raw", camera_info_topic="/camera/camera_info", scan_topic="/scan",
        truth_topic="/ground_truth/odom", landmarks_topic="/ground_truth/landmarks",
    )


@pytest.fixture(scope="module")
def recorded(tmp_path_factory):
    import os

    for module in ("rosbags", "foxglove"):  # a module fixture runs before the autouse check above
        if os.environ.get("VISNAV_REQUIRE_DATA") != "1":
            pytest.importorskip(module)
    from visnav.eval.mcap_log import McapLog

    path = tmp_path_factory.mktemp("rec") / "room.bag"
    with McapLog(path.with_name("record_log.mcap")) as log:
        summary = record_living_room(path, max_time_s=20.0, log=log, **SHORT)
    return path, summary


def test_recording_log_for_a_viewer(recorded):
    from mcap.reader import make_reader

    path, _ = recorded
    with open(path.with_name("record_log.mcap"), "rb") as fh:
        summary = make_reader(fh).get_summary()
    counts = {summary.channels[c].topic: n for c, n in summary.statistics.channel_message_counts.items()}
    assert counts["/camera/image"] == 40 and counts["/scan"] == 201 and counts["/ground_truth/pose"] == 201
    schemas = {summary.schemas[ch.schema_id].name for ch in summary.channels.values()}
    assert {"foxglove.RawImage", "foxglove.LaserScan", "foxglove.PoseInFrame"} <= schemas


def test_recording_holds_every_topic(recorded):
    path, summary = recorded
    counts = summary["counts"]
    assert counts["/camera/image_raw"] == counts["/camera/camera_info"] == 40  # 20 s at 2 Hz
    assert counts["/odom"] == counts["/ground_truth/odom"] == counts["/tf"] == 201
    assert counts["/scan"] == 201 and counts["/tf_static"] == 1 and counts["/ground_truth/landmarks"] == 1
    objects = objects_folder_for(path)
    assert (objects / "objects.json").is_file() and len(list(objects.glob("*/0.png"))) == 12


def test_slam_on_the_recorded_room_repeats_the_direct_run(recorded, cli, tmp_path):
    path, _ = recorded
    _, _, direct = slam_on_living_room(max_time_s=20.0, **SHORT)
    out = tmp_path / "run"
    proc = cli("slam", "--bag", str(path), "--out", str(out), "--log", str(tmp_path / "slam.mcap"))
    assert proc.returncode == 0, proc.stderr
    run = json.loads((out / "metrics.json").read_text())
    # the brief's criterion is 0.01 m; the bag holds the same frames, odometry and start, so it is exact
    assert abs(run["ate_rmse_m"] - direct.metrics["ate_rmse_m"]) < 1e-6
    for key in ("n_landmarks_in_filter", "rejected_observations"):
        assert run[key] == direct.metrics[key]
    assert run["landmark_rmse_all_m"] == pytest.approx(direct.metrics["landmark_rmse_all_m"], abs=1e-6)
    assert run["recognition"]["n_detections"] == direct.metrics["recognition"]["n_detections"] > 0
    assert run["bag"]["image_topic"] == "/camera/image_raw" and run["bag"]["objects"]["0"] == "astronaut"
    for name in ("trajectory_est.tum", "trajectory_gt.tum", "landmarks.json", "grid.png", "report.html"):
        assert (out / name).is_file()
    assert (tmp_path / "slam.mcap").stat().st_size > 0


def _decoded(path) -> dict[str, list]:
    """The messages of an MCAP viewer log by topic, decoded by their embedded schemas."""
    from mcap.reader import make_reader
    from mcap_protobuf.decoder import DecoderFactory

    by_topic: dict[str, list] = {}
    with open(path, "rb") as fh:
        reader = make_reader(fh, decoder_factories=[DecoderFactory()])
        for _, channel, _, msg in reader.iter_decoded_messages():
            by_topic.setdefault(channel.topic, []).append(msg)
    return by_topic


def test_smoother_on_the_recorded_room_repeats_the_direct_run(recorded, cli, tmp_path, require_extra):
    """``slam --bag --estimator smoother`` against ``slam --world living-room --estimator smoother`` with
    the recording's seed, laps, camera rate and length; both write a viewer log (--log)."""
    require_extra("mcap_protobuf", "bags")
    path, _ = recorded
    direct_out, bag_out = tmp_path / "direct", tmp_path / "bag"
    proc = cli("slam", "--world", "living-room", "--estimator", "smoother", "--seed", "0", "--laps", "1",
               "--camera-rate-hz", "2", "--max-time", "20", "--out", str(direct_out),
               "--log", str(tmp_path / "direct.mcap"))
    assert proc.returncode == 0, proc.stderr
    proc = cli("slam", "--bag", str(path), "--estimator", "smoother", "--out", str(bag_out),
               "--log", str(tmp_path / "bag.mcap"))
    assert proc.returncode == 0, proc.stderr
    direct = json.loads((direct_out / "metrics.json").read_text())
    run = json.loads((bag_out / "metrics.json").read_text())
    assert run["estimator"] == direct["estimator"] == "smoother"
    # the brief's criterion is 0.01 m; the bag holds the same frames, odometry and start, so it is exact
    # (measured 0.081792 m both, against 0.1862 m for the odometry alone)
    assert abs(run["ate_rmse_m"] - direct["ate_rmse_m"]) < 1e-6
    assert run["ate_rmse_m"] < 0.6 * run["ate_rmse_odometry_m"]
    for key in ("n_landmarks_in_filter", "rejected_observations"):
        assert run[key] == direct[key]
    assert run["smoother"]["n_keyframes"] == direct["smoother"]["n_keyframes"] > 20
    assert run["recognition"]["n_detections"] == direct["recognition"]["n_detections"] > 0
    assert run["landmark_rmse_all_m"] == pytest.approx(direct["landmark_rmse_all_m"], abs=1e-6)
    assert run["bag"]["image_topic"] == "/camera/image_raw"
    assert json.loads((bag_out / "run.json").read_text())["config"]["estimator"] == "smoother"
    for name in ("trajectory_est.tum", "trajectory_gt.tum", "landmarks.json", "grid.png", "report.html"):
        assert (bag_out / name).is_file()
    from visnav.eval.tum import read_tum

    for folder, log in ((direct_out, "direct.mcap"), (bag_out, "bag.mcap")):
        topics = _decoded(tmp_path / log)
        est = read_tum(folder / "trajectory_est.tum")
        poses = topics["/slam/pose"]
        assert len(poses) == len(est) > 100
        assert poses[-1].pose.position.x == pytest.approx(est.poses[-1, 0], abs=1e-9)
        assert poses[-1].pose.position.y == pytest.approx(est.poses[-1, 1], abs=1e-9)
        (scene,) = topics["/slam/landmarks"]
        ids = sorted(int(e.id.split("-")[1]) for e in scene.entities)
        in_folder = json.loads((folder / "landmarks.json").read_text())["landmarks"]
        assert ids == sorted(lm["id"] for lm in in_folder) and len(ids) == run["n_landmarks_in_filter"]
        assert len(topics["/camera/image"]) == 40 and len(topics["/camera/image/detections"]) == 40
        assert len(topics["/ground_truth/path"]) == 1 and len(topics["/scan"]) > 100


def test_smoother_on_a_bag_imports_no_simulator(recorded):
    """The robot side of ``slam_on_bag(estimator="smoother")`` runs without ``visnav.sim`` (fresh process)."""
    import subprocess
    import sys

    path, _ = recorded
    code = (
        "import sys\n"
        "from pathlib import Path\n"
        "from visnav.datasets.bags import BagSource\n"
        "from visnav.datasets.objects import load_object_database\n"
        "from visnav.pipelines.record import objects_folder_for\n"
        "from visnav.pipelines.slam import slam_on_bag\n"
        f"path = Path({str(path)!r})\n"
        "src = BagSource(path, image_topic='/camera/image_raw', camera_info_topic='/camera/camera_info',\n"
        "                truth_topic='/ground_truth/odom', landmarks_topic='/ground_truth/landmarks')\n"
        "database, _ = load_object_database(objects_folder_for(path))\n"
        "_, run = slam_on_bag(src, database, estimator='smoother')\n"
        "print(run.metrics['ate_rmse_m'], [m for m in sys.modules if m.startswith('visnav.sim')])\n"
    )
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    ate_m, modules = proc.stdout.split(maxsplit=1)
    assert modules.strip() == "[]"
    assert 0.0 < float(ate_m) < 0.15  # measured 0.0818 m (the CLI round trip's figure)


def test_slam_on_bag_in_process(recorded):
    """The library path (no CLI): a BagSource and an object folder."""
    path, _ = recorded
    source = _source(path)
    assert isinstance(source, SensorSource)
    database, names = load_object_database(objects_folder_for(path))
    assert names[0] == "astronaut" and len(names) == 12
    assert source.camera_yaw_rad() == pytest.approx(0.0, abs=1e-12)


@pytest.mark.parametrize("suffix", [".db3", ".mcap"])
def test_ros2_recordings_hold_the_same_data(recorded, tmp_path, suffix):
    """The three formats carry identical frames, odometry and truth (6 s of the same run)."""
    ros1, _ = recorded
    path = tmp_path / f"room{suffix}"
    record_living_room(path, max_time_s=6.0, **SHORT)
    a, b = _source(ros1), _source(path)
    n = len(b.odometry()) - 1  # the last sample of the shorter run stands still
    np.testing.assert_array_equal(b.odometry().v_mps[:n], a.odometry().v_mps[:n])
    np.testing.assert_array_equal(b.ground_truth().poses, a.ground_truth().poses[: len(b.ground_truth())])
    for fa, fb in zip(a.frames(), b.frames(), strict=False):
        assert fa.t_s == fb.t_s
        np.testing.assert_array_equal(fa.image, fb.image)
    np.testing.assert_array_equal(a.camera().K, b.camera().K)


def test_slam_bag_errors(recorded, cli, tmp_path):
    path, _ = recorded
    bad = cli("slam", "--bag", str(path), "--image-topic", "/cam", "--out", str(tmp_path / "x"))
    assert bad.returncode == 2 and bad.stderr.count("\n") == 1
    assert "--image-topic /cam: no such topic" in bad.stderr and "/camera/image_raw" in bad.stderr
    assert not (tmp_path / "x").exists()
    bad = cli("slam", "--bag", str(path), "--objects", str(tmp_path / "none"), "--out", str(tmp_path / "y"))
    assert bad.returncode == 2 and "--objects" in bad.stderr
    bad = cli("slam", "--bag", str(path), "--world", "living-room")
    assert bad.returncode == 2 and "exactly one" in bad.stderr
    bad = cli("slam", "--bag", str(path), "--log", str(tmp_path / "a.txt"))
    assert bad.returncode == 2 and "--log" in bad.stderr and ".mcap" in bad.stderr


def test_sim_record_cli_errors(cli, tmp_path):
    bad = cli("sim", "record", "--out", str(tmp_path / "a.rosbag"))
    assert bad.returncode == 2 and ".bag, .db3 or .mcap" in bad.stderr
    bad = cli("sim", "record", "--out", str(tmp_path / "a.bag"), "--world", "moon")
    assert bad.returncode == 2 and "--world" in bad.stderr


def test_grid_from_the_turtlebot_bag(require_dataset, cli, tmp_path):
    bag = require_dataset("ros_bags") / "turtlebot3_gazebo_scan_odom.bag"
    out = tmp_path / "grid"
    proc = cli("grid", "--bag", str(bag), "--scan-topic", "/scan", "--odom-topic", "/odom", "--out", str(out))
    assert proc.returncode == 0, proc.stderr
    m = json.loads((out / "metrics.json").read_text())
    assert m["n_scans_in_odometry_span"] == 457 and 20 < m["path_length_m"] < 30
    grid = np.load(out / "grid.npy")
    # the Gazebo TurtleBot3 world: a hexagonal arena about 5 m across with 9 pillars
    known = grid != 0
    rows, cols = np.nonzero(known)
    assert 4.0 < 0.1 * (cols.max() - cols.min()) < 7.0 and 4.0 < 0.1 * (rows.max() - rows.min()) < 7.0
    assert (out / "comparison.png").is_file()
    bad = cli("grid", "--bag", str(bag), "--scan-topic", "/laser", "--out", str(tmp_path / "g2"))
    assert bad.returncode == 2 and "/scan (sensor_msgs/msg/LaserScan)" in bad.stderr


def test_husky_odometry_against_gps(require_dataset, cli, tmp_path):
    bag = require_dataset("ros_bags") / "husky_outdoor_odom_imu_gps.bag"
    out = tmp_path / "eval"
    proc = cli("evaluate", "--bag", str(bag), "--reference-topic", "/fix", "--estimate-topic",
                "/husky_velocity_controller/odom", "--out", str(out))
    assert proc.returncode == 0, proc.stderr
    m = json.loads((out / "metrics.json").read_text())
    assert m["n_matched"] == 989 and m["n_fixes_dropped"] == 0
    # odometry drifts over ~360 m: metres off, but far less than the path (a wrong frame would be 100 m)
    assert 1.0 < m["ate_rmse_aligned_m"] < 20.0
    assert m["path_length_reference_m"] == pytest.approx(m["path_length_estimate_m"], rel=0.2)
    assert (out / "reference_enu.csv").read_text().startswith("t_s,east_m,north_m")
    bad = cli("evaluate", "--bag", str(bag), "--reference-topic", "/gps", "--estimate-topic", "/odom")
    assert bad.returncode == 2 and "/fix (sensor_msgs/msg/NavSatFix)" in bad.stderr
