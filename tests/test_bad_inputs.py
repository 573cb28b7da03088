"""Bad inputs as a user meets them: one line on stderr naming the flag or file, exit 2, nothing left.

Each case runs ``visnav`` in-process (``visnav.cli.main``) in an empty working directory, so a
default ``runs/<name>`` folder would appear there; none may.
"""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest

from visnav.cli import main


@pytest.fixture
def inputs(tmp_path: Path, monkeypatch) -> Path:
    """A working directory holding one example of every kind of broken input."""
    monkeypatch.chdir(tmp_path)
    (tmp_path / "adir").mkdir()
    (tmp_path / "afile").write_text("just text\n")
    (tmp_path / "good.tum").write_text("0 0 0 0 0 0 0 1\n1 1 0 0 0 0 0 1\n")
    (tmp_path / "bad.tum").write_text("# header\n0 0 0 0 0 0 0 1\n1 1 oops 0 0 0 0 1\n")
    (tmp_path / "bad.yaml").write_text("a: [1,\n")
    (tmp_path / "bad.geojson").write_text('{"type": "Feature')
    (tmp_path / "notnpz.npz").write_text("not a zip\n")
    (tmp_path / "notimg.png").write_text("hello\n")
    (tmp_path / "bad.log").write_text("FLASER 3 1.0 oops\n")
    cv2.imwrite(str(tmp_path / "tiny.png"), np.zeros((5, 5), np.uint8))
    cv2.imwrite(str(tmp_path / "a.png"), np.zeros((40, 60), np.uint8))
    cv2.imwrite(str(tmp_path / "b.png"), np.zeros((30, 60), np.uint8))
    (tmp_path / "full").mkdir()
    (tmp_path / "full" / "keep.txt").write_text("a user's file\n")
    return tmp_path


STEREO = ["eval", "stereo", "--left", "a.png", "--right", "a.png", "--gt", "a.png", "--scale", "1"]

# (command line, fragments the one error line must contain)
CASES: list[tuple[list[str], tuple[str, ...]]] = [
    # run folders
    (["evaluate", "good.tum", "good.tum", "--out", "afile/run"], ("--out", "is a file")),
    (["evaluate", "good.tum", "good.tum", "--out", "afile"], ("--out", "is a file")),
    (["evaluate", "good.tum", "good.tum", "--out", "/proc/visnav-run"], ("--out", "/proc")),
    (["evaluate", "good.tum", "good.tum", "--out", "full"], ("--out", "not empty", "--overwrite")),
    (["evaluate", "good.tum", "good.tum", "--out", "full", "--overwrite"], ("not a visnav run folder",)),
    # evaluate
    (["evaluate", "missing.tum", "good.tum"], ("missing.tum", "not found")),
    (["evaluate", "adir", "good.tum"], ("adir", "is a folder")),
    (["evaluate", "bad.tum", "good.tum"], ("bad.tum:3",)),
    (["evaluate", "good.tum", "afile"], ("afile:1",)),
    (["evaluate", "good.tum", "good.tum", "--max-diff-s", "-1"], ("--max-diff-s",)),
    # grid
    (["grid", "--carmen", "missing.log"], ("--carmen", "not found")),
    (["grid", "--carmen", "adir"], ("--carmen", "is a folder")),
    (["grid", "--carmen", "bad.log"], ("bad.log",)),
    (["grid", "--carmen", "bad.log", "--resolution", "-1"], ("--resolution",)),
    (["grid", "--carmen", "bad.log", "--max-range", "0"], ("--max-range",)),
    (["grid", "--carmen", "bad.log", "--traversal", "zigzag"], ("--traversal",)),
    (["grid", "--carmen", "bad.log", "--every", "0"], ("--every",)),
    (["grid", "--carmen", "bad.log", "--published", "missing.png"], ("--published", "not found")),
    (["grid", "--carmen", "bad.log", "--seed", "-1"], ("--seed",)),
    # slam
    (["slam"], ("--world", "--dataset")),
    (["slam", "--world", "kitchen"], ("--world", "kitchen")),
    (["slam", "--world", "living-room", "--dataset", "mrclam"], ("exactly one",)),
    (["slam", "--world", "living-room", "--init-mode", "magic"], ("--init-mode", "magic")),
    (["slam", "--world", "living-room", "--estimator", "pf"], ("--estimator", "pf")),
    (["slam", "--world", "living-room", "--bearings", "sonar"], ("--bearings", "sonar")),
    (["slam", "--world", "living-room", "--laps", "0"], ("--laps",)),
    (["slam", "--world", "living-room", "--camera-rate-hz", "0"], ("--camera-rate-hz",)),
    (["slam", "--world", "living-room", "--seed", "-1"], ("--seed",)),
    (["slam", "--dataset", "tum"], ("--dataset", "tum")),
    (["slam", "--dataset", "mrclam", "--sequence", "missing"], ("--sequence", "not found")),
    (["slam", "--dataset", "mrclam", "--sequence", "afile"], ("--sequence", "is a file")),
    (["slam", "--dataset", "mrclam", "--sequence", "adir"], ("adir",)),
    (["slam", "--dataset", "mrclam", "--robot", "0"], ("--robot",)),
    # odometry
    (["odometry", "--dataset", "kitti"], ("--dataset", "kitti")),
    (["odometry", "--sequence", "missing"], ("--sequence", "not found")),
    # localize
    (["localize", "--world", "mars"], ("mars",)),
    (["localize", "--map", "bad.geojson"], ("--map", "--images", "--odometry")),
    (["localize", "--map", "bad.geojson", "--images", "adir", "--odometry", "good.tum"], ("bad.geojson:1",)),
    (["localize", "--map", "missing.geojson", "--images", "adir", "--odometry", "good.tum"], ("--map",)),
    (["localize", "--world", "campus", "--map", "bad.geojson"], ("either --world",)),
    (["localize", "--montecarlo", "-1"], ("--montecarlo",)),
    # teach
    (["teach", "stairs"], ("stairs",)),
    (["teach", "elevator", "--strategy", "random"], ("--strategy", "random")),
    (["teach", "elevator", "--world", "mall"], ("--world", "mall")),
    (["teach", "elevator", "--answers", "missing.yaml"], ("--answers", "not found")),
    (["teach", "elevator", "--answers", "bad.yaml"], ("bad.yaml:2",)),
    (["teach", "elevator", "--answers", "bad.yaml", "--interactive"], ("--answers", "--interactive")),
    (["teach", "elevator", "--model", "nosuch"], ("nosuch",)),
    (["teach", "elevator", "--import", "afile"], ("afile",)),
    (["teach", "elevator", "--db", "adir"], ("--db", "is a folder")),
    (["teach", "elevator", "--pointing-error", "-1"], ("--pointing-error",)),
    # attend
    (["attend", "eval", "--model", "missing.npz"], ("missing.npz",)),
    (["attend", "eval", "--model", "adir"], ("--model", "is a folder")),
    (["attend", "eval", "--model", "notnpz.npz"], ("notnpz.npz", "not an .npz")),
    # eval stereo
    ([*STEREO[:3], "missing.png", *STEREO[4:]], ("missing.png",)),
    ([*STEREO[:3], "notimg.png", *STEREO[4:]], ("notimg.png",)),
    (["eval", "stereo", "--left", "a.png", "--right", "b.png", "--gt", "a.png", "--scale", "1"], ("b.png",)),
    (["eval", "stereo", "--left", "tiny.png", "--right", "tiny.png", "--gt", "tiny.png", "--scale", "1"],
     ("tiny.png", "too small")),
    ([*STEREO[:-1], "0"], ("--scale",)),
    ([*STEREO, "--block-size", "4"], ("--block-size",)),
    ([*STEREO, "--num-disparities", "10"], ("--num-disparities",)),
    ([*STEREO, "--method", "sgm"], ("--method", "sgm")),
    (["eval", "stereo", "--left", "a.png"], ("--right", "--gt")),
    (["eval", "stereo", "--pair", "adir"], ("adir",)),
    # eval vanishing-points, eval buttons
    (["eval", "vanishing-points", "--york", "missing"], ("--york", "not found")),
    (["eval", "vanishing-points", "--york", "adir", "--split", "val"], ("--split", "val")),
    (["eval", "vanishing-points", "--york", "adir"], ("adir",)),
    (["eval", "buttons", "--dir", "missing"], ("--dir", "not found")),
    (["eval", "buttons", "--dir", "afile"], ("--dir", "is a file")),
    (["eval", "buttons", "--dir", "adir", "--mode", "yolo9000"], ("--mode", "yolo9000")),
    (["eval", "buttons", "--dir", "adir", "--iou", "2"], ("--iou",)),
    # demo, unknown command
    (["demo", "--sections", "slam,cooking"], ("--sections",)),
    (["demo", "--laps", "0"], ("--laps",)),
    (["fly"], ("fly",)),
]


@pytest.mark.parametrize(("argv", "fragments"), CASES, ids=[" ".join(c[0]) for c in CASES])
def test_bad_input_is_one_line_and_exit_2_and_leaves_nothing(inputs, capsys, argv, fragments):
    before = sorted(p.relative_to(inputs) for p in inputs.rglob("*"))
    with pytest.raises(SystemExit) as exc:
        main(argv)
    err = capsys.readouterr().err
    assert exc.value.code == 2, err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("visnav: error: "), err
    assert "Traceback" not in err
    for fragment in fragments:
        assert fragment in lines[0], (fragment, lines[0])
    assert sorted(p.relative_to(inputs) for p in inputs.rglob("*")) == before  # no folder left


def test_a_failed_run_replaced_with_overwrite_keeps_no_stale_file(inputs, capsys):
    with pytest.raises(SystemExit) as exc:
        main(["evaluate", "good.tum", "good.tum", "--out", "run"])
    assert exc.value.code == 0
    (inputs / "run" / "stale.txt").write_text("from an older run\n")
    with pytest.raises(SystemExit) as exc:
        main(["evaluate", "good.tum", "good.tum", "--out", "run", "--overwrite"])
    assert exc.value.code == 0
    assert not (inputs / "run" / "stale.txt").exists()
    record = json.loads((inputs / "run" / "run.json").read_text())
    assert record["status"] == "complete"
    assert record["command"] == ["visnav", "evaluate", "good.tum", "good.tum", "--out", "run", "--overwrite"]
    assert record["files"] == ["metrics.json"]
    assert record["seed"] == 0 and record["versions"]["numpy"] == np.__version__
