"""Viewer logs: the Foxglove MCAP file read back with the mcap reader, decoded by its embedded schemas;
the rerun recording read back with rerun's own reader."""

from __future__ import annotations

import numpy as np
import pytest

from visnav.eval.mcap_log import McapLog, MultiLog, NullLog, RerunLog, open_log


@pytest.fixture(autouse=True)
def _extras(require_extra):
    """These tests need the optional extras: skipped without them, failed under VISNAV_REQUIRE_DATA=1."""
    require_extra("foxglove", "bags")
    require_extra("mcap", "bags")
    require_extra("mcap_protobuf", "bags")


def _fill(log) -> None:
    log.pose("/slam/pose", 0.5, [1.0, 2.0, np.pi / 2])
    log.path("/slam/path", 1.0, [[0, 0, 0], [1, 0, 0], [1, 1, 1.5]])
    log.landmarks("/slam/landmarks", 1.0, [4, 9], [[1.0, 2.0], [3.0, 4.0]],
                  [np.diag([0.04, 0.01]), np.diag([0.01, 0.01])])
    occ = np.array([[0.0, 1.0, np.nan], [0.5, 0.2, 0.9]])
    log.grid("/slam/grid", 1.0, occ, [-1.0, -2.0], 0.1)
    img = np.arange(48, dtype=np.uint8).reshape(6, 8)
    log.image("/camera/image", 0.75, img, outlines=[np.array([[1, 1], [5, 1], [5, 4], [1, 4]])], labels=["4"])
    log.scan("/scan", 0.8, np.linspace(-1, 1, 5), [1.0, 2.0, np.inf, 1.5, 1.0])
    log.transform(0.0, "base_link", "laser", [0.1, 0.0, 0.0])


def _read(path):
    from mcap.reader import make_reader
    from mcap_protobuf.decoder import DecoderFactory

    with open(path, "rb") as fh:
        reader = make_reader(fh, decoder_factories=[DecoderFactory()])
        return [(s.name, s.encoding, c.topic, c.message_encoding, m.log_time, p)
                for s, c, m, p in reader.iter_decoded_messages()]


def test_mcap_log_reads_back_by_schema(tmp_path):
    path = tmp_path / "run.mcap"
    with McapLog(path, origin_ns=1_000_000_000) as log:
        _fill(log)
    assert not list(tmp_path.glob(".*.tmp"))
    rows = _read(path)
    schemas = {topic: name for name, _, topic, _, _, _ in rows}
    assert schemas == {
        "/slam/pose": "foxglove.PoseInFrame", "/tf": "foxglove.FrameTransform",
        "/slam/path": "foxglove.PosesInFrame", "/slam/landmarks": "foxglove.SceneUpdate",
        "/slam/grid": "foxglove.Grid", "/camera/image": "foxglove.RawImage",
        "/camera/image/detections": "foxglove.ImageAnnotations", "/scan": "foxglove.LaserScan",
    }
    assert {(enc, menc) for _, enc, _, menc, _, _ in rows} == {("protobuf", "protobuf")}
    by_topic: dict[str, list] = {}
    for _, _, topic, _, t, msg in rows:
        by_topic.setdefault(topic, []).append((t, msg))
    t, pose = by_topic["/slam/pose"][0]
    assert t == 1_500_000_000 and pose.frame_id == "map"
    assert pose.pose.position.x == pytest.approx(1.0)
    assert pose.pose.orientation.z == pytest.approx(np.sqrt(0.5))
    assert sorted(m.child_frame_id for _, m in by_topic["/tf"]) == ["base_link", "laser"]
    assert len(by_topic["/slam/path"][0][1].poses) == 3
    (_, scene), = by_topic["/slam/landmarks"]
    assert [e.id for e in scene.entities] == ["landmark-4", "landmark-9"]
    ring = np.array([[p.x, p.y] for p in scene.entities[0].lines[0].points])
    # the 95 % ellipse of sigma (0.2, 0.1) m: semi-axes 0.2 and 0.1 times sqrt(chi2(2, 0.95)) = 2.448
    assert np.ptp(ring[:, 0]) == pytest.approx(2 * 0.2 * 2.4477, rel=0.02)
    assert np.ptp(ring[:, 1]) == pytest.approx(2 * 0.1 * 2.4477, rel=0.02)
    (_, grid), = by_topic["/slam/grid"]
    assert grid.column_count == 3 and grid.cell_size.x == pytest.approx(0.1)
    assert list(grid.data) == [0, 100, 255, 50, 20, 90] and grid.pose.position.y == pytest.approx(-2.0)
    (_, image), = by_topic["/camera/image"]
    assert (image.width, image.height, image.encoding) == (8, 6, "mono8")
    pixels = np.frombuffer(image.data, np.uint8).reshape(6, 8)
    np.testing.assert_array_equal(pixels, np.arange(48).reshape(6, 8))
    (_, ann), = by_topic["/camera/image/detections"]
    assert len(ann.points[0].points) == 4 and ann.texts[0].text == "4"
    (_, scan), = by_topic["/scan"]
    assert scan.start_angle == pytest.approx(-1.0) and len(scan.ranges) == 5 and np.isinf(scan.ranges[2])


def test_rerun_log_reads_back(tmp_path, require_extra):
    require_extra("rerun", "viz")
    from rerun.chunk import RrdReader

    path = tmp_path / "run.rrd"
    with RerunLog(path) as log:
        _fill(log)
    entities = {str(c.entity_path) for c in RrdReader(str(path)).store().stream()}
    assert {"/map/slam/pose", "/map/slam/landmarks", "/map/slam/landmarks/ellipses", "/map/slam/grid",
            "/camera/image", "/camera/image/detections", "/laser/scan", "/tf/base_link/laser"} <= entities


def test_open_log_and_bad_paths(tmp_path, require_extra):
    require_extra("rerun", "viz")
    null = open_log()
    assert isinstance(null, NullLog) and not null
    null.pose("/x", 0.0, [0, 0, 0])  # no-op
    both = open_log(tmp_path / "a.mcap", tmp_path / "a.rrd")
    assert isinstance(both, MultiLog)
    _fill(both)
    both.close()
    assert (tmp_path / "a.mcap").stat().st_size > 0 and (tmp_path / "a.rrd").stat().st_size > 0
    with pytest.raises(Exception, match="must end in .mcap"):
        McapLog(tmp_path / "a.json")
    with pytest.raises(Exception, match="must end in .rrd"):
        RerunLog(tmp_path / "a.mcap")
