"""``--log`` on the commands that log their finished run folder (visnav.eval.run_log)."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest

from visnav.eval.mcap_log import RunLog
from visnav.eval.run_log import log_run_folder
from visnav.eval.tum import write_tum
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
