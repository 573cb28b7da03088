"""SLAM pipelines and `visnav slam`: a short MRCLAM segment, the living room, the CLI."""

from __future__ import annotations

import json

import numpy as np
import pytest

from visnav.eval import Report, read_tum
from visnav.pipelines.slam import run_living_room_slam, slam_on_living_room, slam_on_mrclam


def test_mrclam_short_segment_beats_dead_reckoning(require_dataset):
    folder = require_dataset("MRCLAM_Dataset6")
    run = slam_on_mrclam(folder, 3, init_mode="inverse-depth", max_time_s=150.0)
    m = run.metrics
    assert m["n_landmarks"] >= 5
    # measured: 0.227 m against 0.704 m for dead reckoning; with no update, a wrong Jacobian sign or
    # the paper's zero cross-covariance the estimate is no better than dead reckoning
    assert m["ate_rmse_m"] < 0.3
    assert m["ate_rmse_m"] < 0.5 * m["ate_rmse_odometry_m"]
    assert np.all(np.isfinite(run.result.trajectory.poses))


def test_living_room_geometry_one_lap_corrects_heading():
    _, stream, run = slam_on_living_room(seed=1, laps=1, init_mode="inverse-depth", bearings="geometry")
    m = run.metrics
    assert len(stream.t_s) > 100
    assert m["final_heading_error_deg"] < m["final_heading_error_odometry_deg"]
    assert m["ate_rmse_m"] < m["ate_rmse_odometry_m"]
    assert m["n_landmarks_in_filter"] >= 6
    # the map holds only landmarks whose position std fell under 0.15 m; the rest are candidates
    assert 1 <= m["n_landmarks"] <= m["n_landmarks_in_filter"]
    assert m["n_landmarks"] + m["n_landmarks_unregistered"] == m["n_landmarks_in_filter"]
    for lm in run.result.landmarks.values():
        if lm.registered:
            assert np.sqrt(np.linalg.eigvalsh(lm.cov)[-1]) < 0.15


def test_living_room_from_pixels_short(tmp_path):
    """Pixels end to end on a short stretch: frames rendered, posters recognised, map and files written."""
    report = Report("t")
    m = run_living_room_slam(
        tmp_path,
        report,
        seed=0,
        laps=1,
        bearings="pixels",
        camera_rate_hz=2.0,
        max_time_s=12.0,
        with_grid=True,
    )
    # measured (seed 0, 12 s, 2 Hz): 20 detections, recall 0.52, 0 false, median bearing error 0.12 mrad;
    # ATE 0.017 m against 0.058 m for odometry, final heading error 1.7 deg against 6.1 deg
    rec = m["recognition"]
    assert rec["n_detections"] >= 15 and rec["recall"] > 0.45 and rec["false_detections"] == 0
    assert rec["bearing_error_median_rad"] < 1e-3  # a pixel-to-bearing sign or focal error is >> 1 mrad
    assert m["ate_rmse_m"] < 0.5 * m["ate_rmse_odometry_m"]
    assert m["final_heading_error_deg"] < 0.5 * m["final_heading_error_odometry_deg"]
    assert m["nees_mean"] < 3.0  # time-averaged robot NEES (3 dof): over-confidence pushes it up
    for name in (
        "trajectory_est.tum",
        "trajectory_gt.tum",
        "trajectory_odom.tum",
        "landmarks.json",
        "metrics.json",
        "slam.png",
        "grid.png",
        "grid.npy",
    ):
        assert (tmp_path / name).is_file(), name
    saved = json.loads((tmp_path / "metrics.json").read_text())
    for key in (
        "ate_rmse_m",
        "ate_rmse_aligned_m",
        "ate_rmse_odometry_m",
        "final_heading_error_deg",
        "landmark_rmse_m",
        "n_landmarks",
        "nees_mean",
        "rejected_observations",
        "update_us_median",
        "realtime_factor",
        "init_mode",
    ):
        assert key in saved, key
    est = read_tum(tmp_path / "trajectory_est.tum")
    assert len(est) > 100
    lms = json.loads((tmp_path / "landmarks.json").read_text())["landmarks"]
    assert all(np.shape(lm["cov_m2"]) == (2, 2) for lm in lms)


@pytest.mark.parametrize(("mode", "calibrate"), [("paper", "--no-calibrate"), ("consistent", "--calibrate")])
def test_cli_living_room_smoke(tmp_path, mode, calibrate):
    from visnav.cli import main

    out = tmp_path / mode
    with pytest.raises(SystemExit) as exc:
        main(
            [
                "slam",
                "--world",
                "living-room",
                "--laps",
                "1",
                "--bearings",
                "geometry",
                "--max-time",
                "30",
                "--init-mode",
                mode,
                calibrate,
                "--out",
                str(out),
            ]
        )
    assert exc.value.code == 0
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["init_mode"] == mode
    assert metrics["odometry_calibration"] == (calibrate == "--calibrate")
    assert (out / "report.html").is_file()


def test_cli_mrclam_smoke(tmp_path, require_dataset):
    from visnav.cli import main

    folder = require_dataset("MRCLAM_Dataset6")
    with pytest.raises(SystemExit) as exc:
        main(
            [
                "slam",
                "--dataset",
                "mrclam",
                "--robot",
                "2",
                "--sequence",
                str(folder),
                "--max-time",
                "40",
                "--out",
                str(tmp_path),
            ]
        )
    assert exc.value.code == 0
    assert json.loads((tmp_path / "metrics.json").read_text())["sequence"]["robot"] == 2


@pytest.mark.parametrize(
    "args, message",
    [
        (["slam"], "exactly one of"),
        (["slam", "--world", "moon"], "living-room"),
        (["slam", "--world", "living-room", "--init-mode", "magic"], "init-mode"),
        (["slam", "--dataset", "mrclam", "--sequence", "/nonexistent/folder"], "not found"),
    ],
)
def test_cli_errors_are_one_line(args, message, capsys, tmp_path):
    from visnav.cli import main

    with pytest.raises(SystemExit) as exc:
        main([*args, "--out", str(tmp_path)])
    assert exc.value.code == 2
    err = capsys.readouterr().err
    lines = [line for line in err.splitlines() if line.strip()]
    assert len(lines) == 1 and message in lines[0]


def test_living_room_turn_rate_calibration_is_on_by_default_and_can_be_switched_off():
    from visnav.pipelines.slam import LIVING_ROOM_DEFAULTS, MRCLAM_DEFAULTS, make_slam
    from visnav.slam import CalibratedOdometryModel, RateOdometryModel

    assert isinstance(make_slam(LIVING_ROOM_DEFAULTS, "inverse-depth").motion, CalibratedOdometryModel)
    assert isinstance(make_slam(MRCLAM_DEFAULTS, "inverse-depth").motion, RateOdometryModel)
    assert isinstance(
        make_slam(MRCLAM_DEFAULTS, "inverse-depth", calibration=True).motion, CalibratedOdometryModel
    )
    runs = {}
    for calib in (True, False):
        _, _, runs[calib] = slam_on_living_room(
            seed=1, laps=1, bearings="geometry", slam_options={"calibration": calib}
        )
    on, off = runs[True].metrics, runs[False].metrics
    assert on["odometry_calibration"] and not off["odometry_calibration"]
    assert "odometry_turn_scale" not in off
    # the simulated encoders over-report turns: the estimate moves below 1 and stays plausible
    assert 0.85 < on["odometry_turn_scale"] < 0.99
    assert on["final_heading_error_deg"] < on["final_heading_error_odometry_deg"]
    assert runs[True].result.pose_covs.shape[1:] == (3, 3)
