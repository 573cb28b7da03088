"""ROS bags: reading the staged bags, decoding every message type, writing all three formats, bad bags."""

from __future__ import annotations

import shutil
import subprocess
import sys

import numpy as np
import pytest

from visnav.datasets.bag_writer import OPTICAL_QUATERNION, BagWriter, quaternion_of_yaw
from visnav.datasets.bags import (
    BagSource,
    bag_info,
    decode_camera_info,
    decode_image,
    open_bag,
    planar_mount,
    read_camera_yaml,
)
from visnav.errors import DataFormatError, DataNotFoundError
from visnav.sensors import CameraInfo, SensorSource

# message counts of SOURCE.md (and of `rosbag info` for the bags it does not list in full)
STAGED = {
    "husky_outdoor_odom_imu_gps.bag": {
        "/husky_velocity_controller/odom": 3952, "/imu/data": 11865, "/fix": 989,
    },
    "jackal_sim_odom_imu.bag": {"/jackal_velocity_controller/odom": 3060, "/imu/data": 3061},
    "raspicam_aruco_images.bag": {"/raspicam_node/image/compressed": 1, "/raspicam_node/camera_info": 15},
    "raspicam_aruco_marker.bag": {"/raspicam_node/image/compressed": 1, "/raspicam_node/camera_info": 1},
    "raspicam_fiducial_board_611.bag": {"raspicam_node/camera/image/compressed": 1},
    "fiducial_transforms_custom_msg.bag": {"/fiducial_transforms": 1},
    "turtlebot3_gazebo_scan_odom.bag": {"/scan": 457, "/odom": 2741, "/imu": 2253},
}


@pytest.fixture(autouse=True)
def _extras(require_extra):
    """These tests need the optional extras: skipped without them, failed under VISNAV_REQUIRE_DATA=1."""
    require_extra("rosbags", "bags")


def _cli(*args: str) -> subprocess.CompletedProcess:
    cmd = [sys.executable, "-m", "visnav", *args]
    return subprocess.run(cmd, capture_output=True, text=True, timeout=120)


@pytest.fixture
def bags(require_dataset):
    return require_dataset("ros_bags")


@pytest.mark.parametrize("name", sorted(STAGED))
def test_staged_bag_counts(bags, name):
    info = bag_info(bags / name)
    counts = {t.name: t.count for t in info.topics}
    for topic, n in STAGED[name].items():
        assert counts[topic] == n
    assert info.format == "rosbag1" and info.n_messages == sum(counts.values())


def test_husky_rates_and_duration(bags):
    info = bag_info(bags / "husky_outdoor_odom_imu_gps.bag")
    rates = {t.name: t.rate_hz for t in info.topics}
    assert info.duration_s == pytest.approx(395.3, abs=0.1)
    assert rates["/fix"] == pytest.approx(2.5, abs=0.05)
    assert rates["/husky_velocity_controller/odom"] == pytest.approx(10.0, abs=0.1)


def test_custom_message_type_from_the_bag(bags):
    with open_bag(bags / "fiducial_transforms_custom_msg.bag") as bag:
        (m,) = list(bag.messages())
    assert m.msgtype == "fiducial_msgs/msg/FiducialTransformArray"
    assert m.msg.image_seq == 4957
    assert [t.fiducial_id for t in m.msg.transforms][0] == 103
    assert np.isfinite(m.msg.transforms[0].transform.translation.z)


def test_compressed_image_and_camera_info(bags):
    src = BagSource(
        bags / "raspicam_aruco_images.bag", odom_topic=None, image_topic="/raspicam_node/image/compressed",
        camera_info_topic="/raspicam_node/camera_info",
    )
    info = src.camera()
    assert (info.width, info.height) == (1280, 960)
    assert info.K[0, 0] == pytest.approx(1014.343, abs=0.01) and info.distorted
    (frame,) = list(src.frames())
    assert frame.image.shape == (960, 1280) and frame.image.dtype == np.uint8
    assert 20 < frame.image.mean() < 235  # a real photo, not a blank buffer

    from visnav.vision.undistort import Undistorter

    und = Undistorter(info)
    out = und(frame.image)
    assert out.shape == frame.image.shape and np.abs(out.astype(int) - frame.image).mean() > 1.0
    with pytest.raises(Exception, match="does not match"):
        und(frame.image[:100])


def test_topic_without_leading_slash(bags):
    src = BagSource(
        bags / "raspicam_fiducial_board_611.bag", odom_topic=None,
        image_topic="raspicam_node/camera/image/compressed",
        camera_info_topic="/raspicam_node/camera/camera_info",
    )
    assert next(src.frames()).image.shape == (720, 1280)


def test_laser_scan_inf_and_odometry(bags):
    src = BagSource(bags / "turtlebot3_gazebo_scan_odom.bag", odom_topic="/odom", scan_topic="/scan")
    assert isinstance(src, SensorSource)
    scans = src.scans()
    assert scans.ranges_m.shape == (457, 360) and scans.max_range_m == pytest.approx(3.5)
    assert np.isinf(scans.ranges_m).any() and np.all(scans.ranges_m[np.isfinite(scans.ranges_m)] <= 3.5)
    path = src.odometry_trajectory()
    assert len(path) == 2741 and 20 < path.path_length_m() < 30
    from visnav.estimation import integrate_odometry

    # the twist and the pose of the same messages tell the same path
    twist_path = integrate_odometry(src.odometry(), path.poses[0])
    assert twist_path.path_length_m() == pytest.approx(path.path_length_m(), rel=0.05)


def test_navsat_fix(bags):
    from visnav.datasets.bags import navsat_arrays

    with open_bag(bags / "husky_outdoor_odom_imu_gps.bag") as bag:
        fixes = navsat_arrays(bag.messages(["/fix"]), bag.start_ns())
    assert fixes["t_s"].size == 989
    assert np.all(np.abs(fixes["lat_deg"]) <= 90) and np.ptp(fixes["lat_deg"]) < 0.01
    assert np.nanmedian(fixes["horizontal_std_m"]) > 0


def test_broken_index_is_one_line_or_recovered(bags):
    path = bags / "hokuyo_scan_bad_index.bag"
    with pytest.raises(DataFormatError, match="index is damaged.*--recover"):
        bag_info(path)
    info = bag_info(path, recover=True)
    assert info.recovered and {t.name: t.count for t in info.topics} == {"/scan": 360}
    scans = BagSource(path, odom_topic=None, scan_topic="/scan", recover=True).scans()
    assert scans.ranges_m.shape == (360, 681) and np.isfinite(scans.ranges_m).mean() > 0.5
    proc = _cli("bag", "info", str(path))
    assert proc.returncode == 2 and proc.stderr.count("\n") == 1 and "Traceback" not in proc.stderr
    assert _cli("bag", "info", str(path), "--recover").returncode == 0


def test_old_format_is_one_line(bags):
    proc = _cli("bag", "info", str(bags / "hokuyo_scan_rosrecord_v12.bag"))
    assert proc.returncode == 2 and proc.stderr.count("\n") == 1
    assert "V1.2" in proc.stderr and "hokuyo_scan_rosrecord_v12.bag" in proc.stderr


def test_missing_topic_lists_the_topics(bags):
    with pytest.raises(DataFormatError, match=r"--scan-topic /laser: no such topic.*/scan \(sensor_msgs"):
        BagSource(bags / "turtlebot3_gazebo_scan_odom.bag", scan_topic="/laser",
                  flags={"scan_topic": "--scan-topic"})
    with pytest.raises(DataFormatError, match="is sensor_msgs/msg/Imu, expected"):
        BagSource(bags / "turtlebot3_gazebo_scan_odom.bag", odom_topic="/imu")


def test_truncated_bag_names_itself(bags, tmp_path):
    data = (bags / "husky_outdoor_odom_imu_gps.bag").read_bytes()
    cut = tmp_path / "cut.bag"
    cut.write_bytes(data[: len(data) // 2])
    with pytest.raises(DataFormatError, match="cut.bag"):
        with open_bag(cut) as bag:
            list(bag.messages())
    proc = _cli("bag", "info", str(cut))
    assert proc.returncode == 2 and "cut.bag" in proc.stderr and "Traceback" not in proc.stderr


def test_not_a_bag(tmp_path):
    (tmp_path / "x.txt").write_text("hello")
    with pytest.raises(DataFormatError, match="not a ROS bag"):
        open_bag(tmp_path / "x.txt")
    with pytest.raises(DataNotFoundError, match="not found"):
        open_bag(tmp_path / "none.bag")
    (tmp_path / "empty.bag").write_bytes(b"")
    with pytest.raises(DataFormatError, match="empty"):
        open_bag(tmp_path / "empty.bag")


# ------------------------------------------------------------------------------ writing
def _write_sample(path, yaw_camera: float = 0.0) -> dict:
    rng = np.random.default_rng(3)
    images = rng.integers(0, 256, (4, 24, 32), dtype=np.uint8)
    K = np.array([[30.0, 0, 15.5], [0, 30.0, 11.5], [0, 0, 1]])
    angles = np.linspace(-np.pi / 2, np.pi / 2, 19)
    ranges = np.where(rng.random((4, 19)) < 0.2, np.inf, rng.uniform(0.3, 3.9, (4, 19)))
    # the optical frame turned by yaw_camera about the robot's z axis
    qz = quaternion_of_yaw(yaw_camera)
    from scipy.spatial.transform import Rotation

    q_opt = (Rotation.from_quat(qz) * Rotation.from_quat(OPTICAL_QUATERNION)).as_quat()
    with BagWriter(path) as w:
        w.transforms("/tf_static", 0.0, [
            ("base_link", "laser", (0.1, 0.02, 0.3), quaternion_of_yaw(0.05)),
            ("base_link", "camera_optical_frame", (0.0, 0.0, 0.8), tuple(q_opt)),
        ])
        w.landmarks("/ground_truth/landmarks", 0.0, [3, 7], [[1.0, 2.0], [3.0, -4.0]], ["a", "b"])
        for k in range(4):
            t = 0.25 * k
            w.odometry("/odom", t, [0.1 * k, 0.0, 0.2 * k], 0.4, 0.8)
            w.odometry("/ground_truth/odom", t, [0.1 * k, 0.01, 0.2 * k], 0.4, 0.8, frame_id="map")
            w.image("/camera/image_raw", t, images[k], "camera_optical_frame")
            w.camera_info("/camera/camera_info", t, CameraInfo(32, 24, K, [0.1, -0.02, 0, 0, 0]),
                          "camera_optical_frame")
            w.scan("/scan", t, angles, ranges[k], range_min_m=0.2, range_max_m=4.0)
    return {"images": images, "K": K, "ranges": ranges, "angles": angles}


@pytest.mark.parametrize("suffix", [".bag", ".db3", ".mcap"])
def test_write_and_read_back(tmp_path, suffix):
    path = tmp_path / f"sample{suffix}"
    sample = _write_sample(path, yaw_camera=0.3)
    assert not list(tmp_path.glob(".*.tmp"))  # the temporary folder is gone
    info = bag_info(path)
    assert {t.name: t.count for t in info.topics}["/camera/image_raw"] == 4
    src = BagSource(
        path, image_topic="/camera/image_raw", camera_info_topic="/camera/camera_info", scan_topic="/scan",
        truth_topic="/ground_truth/odom", landmarks_topic="/ground_truth/landmarks",
    )
    odo = src.odometry()
    np.testing.assert_allclose(odo.t_s, [0, 0.25, 0.5, 0.75], atol=1e-9)
    np.testing.assert_array_equal(odo.v_mps, 0.4)
    np.testing.assert_allclose(src.odometry_trajectory().poses[:, 2], [0, 0.2, 0.4, 0.6], atol=1e-12)
    np.testing.assert_allclose(src.start_pose(), [0.0, 0.01, 0.0], atol=1e-12)
    frames = list(src.frames())
    for frame, image in zip(frames, sample["images"], strict=True):
        np.testing.assert_array_equal(frame.image, image)
    cam = src.camera()
    np.testing.assert_array_equal(cam.K, sample["K"])
    assert cam.D[0] == pytest.approx(0.1)
    scans = src.scans()
    np.testing.assert_allclose(scans.T_robot_sensor, [0.1, 0.02, 0.05], atol=1e-12)
    np.testing.assert_allclose(scans.angles_rad, sample["angles"], atol=1e-6)
    finite = np.isfinite(sample["ranges"])
    np.testing.assert_array_equal(np.isfinite(scans.ranges_m), finite)
    np.testing.assert_allclose(scans.ranges_m[finite], sample["ranges"][finite], rtol=1e-6)
    assert src.camera_yaw_rad() == pytest.approx(0.3, abs=1e-9)
    lm = src.landmarks_true()
    assert set(lm) == {3, 7} and np.allclose(lm[7], [3.0, -4.0])


def test_writer_refuses_to_overwrite(tmp_path):
    path = tmp_path / "a.bag"
    _write_sample(path)
    with pytest.raises(Exception, match="exists"):
        BagWriter(path)
    with pytest.raises(Exception, match=r"\.bag, \.db3 or \.mcap"):
        BagWriter(tmp_path / "a.txt")


def test_decode_image_encodings():
    from types import SimpleNamespace

    grey = np.arange(12, dtype=np.uint8).reshape(3, 4)
    padded = np.zeros((3, 6), np.uint8)
    padded[:, :4] = grey
    msg = SimpleNamespace(encoding="mono8", height=3, width=4, step=6, data=padded.reshape(-1))
    np.testing.assert_array_equal(decode_image(msg, "sensor_msgs/msg/Image"), grey)
    rgb = np.stack([grey, grey + 1, grey + 2], axis=2)
    msg = SimpleNamespace(encoding="rgb8", height=3, width=4, step=12, data=rgb.reshape(-1))
    np.testing.assert_array_equal(decode_image(msg, "sensor_msgs/msg/Image"), rgb[..., ::-1])
    msg = SimpleNamespace(encoding="bgr8", height=3, width=4, step=12, data=rgb.reshape(-1))
    np.testing.assert_array_equal(decode_image(msg, "sensor_msgs/msg/Image"), rgb)
    with pytest.raises(ValueError, match="16UC1"):
        decode_image(SimpleNamespace(encoding="16UC1", height=1, width=1, step=2, data=b"ab"),
                     "sensor_msgs/msg/Image")
    import cv2

    png = cv2.imencode(".png", grey)[1]
    out = decode_image(SimpleNamespace(format="png", data=png), "sensor_msgs/msg/CompressedImage")
    np.testing.assert_array_equal(out, grey)
    with pytest.raises(ValueError, match="could not be decoded"):
        decode_image(SimpleNamespace(format="jpeg", data=b"nope"), "sensor_msgs/msg/CompressedImage")


def test_camera_info_models():
    from types import SimpleNamespace

    K = [500.0, 0, 320, 0, 500, 240, 0, 0, 1]
    ros1 = SimpleNamespace(width=640, height=480, K=K, D=[0.1, 0, 0, 0, 0], distortion_model="plumb_bob")
    assert decode_camera_info(ros1).distorted
    eq = SimpleNamespace(width=640, height=480, k=K, d=[0.1, 0, 0, 0], distortion_model="equidistant")
    with pytest.raises(ValueError, match="equidistant"):
        decode_camera_info(eq)


def test_planar_mount_of_an_optical_frame():
    from scipy.spatial.transform import Rotation

    q = (Rotation.from_euler("z", -0.7) * Rotation.from_quat(OPTICAL_QUATERNION)).as_quat()
    mount = planar_mount(np.array([0.2, 0.1, 0.5, *q]), optical=True)
    np.testing.assert_allclose(mount, [0.2, 0.1, -0.7], atol=1e-12)


def test_camera_yaml(tmp_path):
    good = tmp_path / "cam.yaml"
    good.write_text(
        "image_width: 320\nimage_height: 240\n"
        "camera_matrix: {rows: 3, cols: 3, data: [277, 0, 159.5, 0, 277, 119.5, 0, 0, 1]}\n"
        "distortion_model: plumb_bob\ndistortion_coefficients: {rows: 1, cols: 5, data: [0, 0, 0, 0, 0]}\n"
    )
    info = read_camera_yaml(good)
    assert info.K[0, 2] == 159.5 and not info.distorted
    bad = tmp_path / "bad.yaml"
    bad.write_text("image_width: 320\nimage_height: 240\ncamera_matrix: {data: [1, 2]}\n")
    with pytest.raises(DataFormatError, match="bad.yaml: camera_matrix: expected 9"):
        read_camera_yaml(bad)


def test_bag_folder_of_ros2(tmp_path):
    """A ROS 2 bag folder (metadata.yaml + storage file), as ros2 bag record writes it, is read too."""
    from rosbags.rosbag2 import Writer
    from rosbags.typesys import Stores, get_typestore

    ts = get_typestore(Stores.ROS2_HUMBLE)
    with Writer(tmp_path / "folder_bag", version=9) as w:
        conn = w.add_connection("/chatter", "std_msgs/msg/String", typestore=ts)
        w.write(conn, 5, ts.serialize_cdr(ts.types["std_msgs/msg/String"](data="hi"), "std_msgs/msg/String"))
    with open_bag(tmp_path / "folder_bag") as bag:
        (m,) = list(bag.messages())
    assert m.msg.data == "hi" and bag.format == "rosbag2"
    shutil.rmtree(tmp_path / "folder_bag")


@pytest.mark.parametrize("suffix", [".db3", ".mcap"])
def test_truncated_ros2_file_names_itself(tmp_path, suffix):
    full = tmp_path / f"full{suffix}"
    _write_sample(full)
    cut = tmp_path / f"cut{suffix}"
    cut.write_bytes(full.read_bytes()[: full.stat().st_size // 2])
    with pytest.raises(DataFormatError, match=f"cut\\{suffix}"):
        with open_bag(cut) as bag:
            list(bag.messages())
