"""``--log`` on the commands that log their finished run folder (visnav.eval.run_log)."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest

from visnav.eval.mcap_log import RunLog
from visnav.eval.run_log import log_run_folder
from visnav.eval.tum import read_tum, write_tum
from visnav.io import save_json, save_npy
from visnav.trajectory import Trajectory


class Recorder(RunLog):
    def __init__(self) -> None:
        self.calls: list[tuple[str, str, tuple, dict]] = []

    def pose(self, topic, t_s, pose, **kw):
        self.calls.append(("pose", topic, (t_s, np.asarray(pose)), kw))

    def path(self, topic, t_s, poses, **kw):
        self.calls.append(("path", topic, (t_s, np.asarray(poses)), kw))

    def landmarks(self, topic, t_s, ids, means, covs, **kw):
        arrays = (np.asarray(ids), np.asarray(means), np.asarray(covs))
        self.calls.append(("landmarks", topic, (t_s, *arrays), kw))

    def grid(self, topic, t_s, occupancy, origin_xy_m, resolution_m, **kw):
        self.calls.append(("grid", topic, (t_s, np.asarray(occupancy), tuple(origin_xy_m), resolution_m), kw))

    def image(self, topic, t_s, image, **kw):
        self.calls.append(("image", topic, (t_s, np.asarray(image)), kw))


def test_a_run_folder_is_sent_in_its_own_terms(tmp_path):
    t = np.arange(5.0)
    poses = np.column_stack([t, 2 * t, 0.1 * t])
    write_tum(tmp_path / "trajectory_est.tum", Trajectory(t, poses))
    write_tum(tmp_path / "sub" / "trajectory_gt.tum", Trajectory(t + 1, poses))
    save_json(tmp_path / "landmarks.json", {"landmarks": [
        {"id": 7, "mean_xy_m": [1.0, 2.0], "cov_m2": [[0.1, 0.0], [0.0, 0.2]]},
        {"id": 9, "note": "no estimate"},
    ]})
    log_odds = np.array([[0.0, 2.0], [-2.0, 0.0]])
    save_npy(tmp_path / "grid.npy", log_odds)
    save_json(tmp_path / "metrics.json", {"grid": {"extent_m": [-1.0, 0.0, 3.0, 4.0], "resolution_m": 0.5}})
    cv2.imwrite(str(tmp_path / "plot.png"), np.full((4, 6), 200, np.uint8))
    rec = Recorder()
    counts = log_run_folder(tmp_path, rec)
    assert counts == {"paths": 2, "poses": 5, "landmarks": 1, "grids": 1, "images": 1}
    by_kind = {}
    for kind, topic, args, _ in rec.calls:
        by_kind.setdefault(kind, []).append((topic, args))
    assert {topic for topic, _ in by_kind["path"]} == {"/trajectory_est/path", "/sub/trajectory_gt/path"}
    assert [topic for topic, _ in by_kind["pose"]] == ["/trajectory_est/pose"] * 5  # only the estimate
    np.testing.assert_allclose(by_kind["pose"][3][1][1], poses[3])
    _, (t_s, ids, means, covs) = by_kind["landmarks"][0]
    assert t_s == 5.0 and ids.tolist() == [7] and means.tolist() == [[1.0, 2.0]] and covs[0, 1, 1] == 0.2
    _, (_, occupancy, origin, resolution) = by_kind["grid"][0]
    assert origin == (-1.0, 3.0) and resolution == 0.5
    assert np.isnan(occupancy[0, 0]) and np.isnan(occupancy[1, 1])  # log-odds 0: never observed
    assert occupancy[0, 1] == pytest.approx(1 / (1 + np.exp(-2.0))) and occupancy[1, 0] < 0.5
    assert by_kind["image"][0][0] == "/plots/plot" and by_kind["image"][0][1][1].shape == (4, 6)


def test_odometry_command_writes_a_viewer_log(require_dataset, require_extra, tmp_path):
    from visnav.cli import main

    require_extra("mcap", "bags")
    from mcap.reader import make_reader

    folder = require_dataset("MRCLAM_Dataset6")
    log = tmp_path / "run.mcap"
    with pytest.raises(SystemExit) as exc:
        main(["odometry", "--sequence", str(folder), "--robot", "1", "--out", str(tmp_path / "o"),
              "--log", str(log)])
    assert exc.value.code == 0
    with open(log, "rb") as fh:
        summary = make_reader(fh).get_summary()
    counts = {c.topic: summary.statistics.channel_message_counts[c.id] for c in summary.channels.values()}
    assert counts["/trajectory_odom/path"] == 1 and counts["/trajectory_gt/path"] == 1
    assert any(topic.startswith("/plots/") for topic in counts)
    schemas = {s.name for s in summary.schemas.values()}
    assert "foxglove.PosesInFrame" in schemas and "foxglove.RawImage" in schemas
    record = json.loads((tmp_path / "o" / "run.json").read_text())
    assert record["status"] == "complete"


def test_localize_command_writes_a_viewer_log(require_extra, tmp_path):
    """The campus localisation's estimate (every pose) and its plots reach the log."""
    from visnav.cli import main

    require_extra("mcap", "bags")
    from mcap.reader import make_reader

    log = tmp_path / "run.mcap"
    with pytest.raises(SystemExit) as exc:
        main(["localize", "--world", "campus", "--max-frames", "3", "--out", str(tmp_path / "l"),
              "--log", str(log)])
    assert exc.value.code == 0
    with open(log, "rb") as fh:
        summary = make_reader(fh).get_summary()
    counts = {c.topic: summary.statistics.channel_message_counts[c.id] for c in summary.channels.values()}
    n_est = len(read_tum(next((tmp_path / "l").rglob("*est*.tum"))))
    pose_topics = [t for t in counts if t.endswith("/pose")]
    assert pose_topics and counts[pose_topics[0]] == n_est > 1
    assert any(topic.startswith("/plots/") for topic in counts)


def test_smoother_slam_writes_a_viewer_log(require_dataset, require_extra, tmp_path):
    """``slam --estimator smoother --log``: every smoothed pose, the paths and the map reach the log, read
    back by the mcap reader and decoded by the embedded schemas (MRCLAM robot 3, the first 150 s)."""
    from visnav.cli import main

    require_extra("mcap", "bags")
    require_extra("mcap_protobuf", "bags")
    from mcap.reader import make_reader
    from mcap_protobuf.decoder import DecoderFactory

    folder = require_dataset("MRCLAM_Dataset6")
    log, out = tmp_path / "run.mcap", tmp_path / "s"
    with pytest.raises(SystemExit) as exc:
        main(["slam", "--dataset", "mrclam", "--sequence", str(folder), "--robot", "3", "--max-time", "150",
              "--estimator", "smoother", "--out", str(out), "--log", str(log)])
    assert exc.value.code == 0
    topics: dict[str, list] = {}
    with open(log, "rb") as fh:
        reader = make_reader(fh, decoder_factories=[DecoderFactory()])
        for _, channel, _, msg in reader.iter_decoded_messages():
            topics.setdefault(channel.topic, []).append(msg)
    est = read_tum(out / "trajectory_est.tum")
    poses = topics["/slam/pose"]
    assert len(poses) == len(est) > 100 and len(topics["/tf"]) == len(est)
    np.testing.assert_allclose([poses[-1].pose.position.x, poses[-1].pose.position.y], est.poses[-1, :2],
                               atol=1e-9)
    assert {"/slam/path", "/odometry/path", "/ground_truth/path"} <= set(topics)
    assert len(topics["/slam/path"][0].poses) == len(est)
    (scene,) = topics["/slam/landmarks"]
    landmarks = json.loads((out / "landmarks.json").read_text())["landmarks"]
    assert sorted(e.id for e in scene.entities) == sorted(f"landmark-{lm['id']}" for lm in landmarks)
    assert len(landmarks) >= 4
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["estimator"] == "smoother" and metrics["n_landmarks_in_filter"] == len(landmarks)
    assert metrics["ate_rmse_m"] < 0.6 * metrics["ate_rmse_odometry_m"]  # measured 0.20 against 0.70
