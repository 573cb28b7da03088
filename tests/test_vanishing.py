"""Vanishing points: metrics, synthetic Manhattan scenes, York Urban ground truth, the eval commands."""

from __future__ import annotations

import json

import numpy as np
import pytest

from visnav.errors import ConfigError, DataNotFoundError
from visnav.eval.vanishing_metrics import angular_errors_deg, area_under_recall, vp_accuracy
from visnav.vision.lines import LineSegments, SegmentDetector, camera_matrix, interpretation_normals
from visnav.vision.vanishing import (
    ManhattanVPEstimator,
    fit_vanishing_direction,
    vanishing_direction_bearing_rad,
)

F, CX, CY, W, H = 600.0, 320.0, 240.0, 640, 480
K = camera_matrix(F, CX, CY)


def _rotation(rng: np.random.Generator, max_deg: float = 35.0) -> np.ndarray:
    """A camera looking roughly horizontally at a Manhattan scene: yaw any, pitch/roll small."""
    from scipy.spatial.transform import Rotation

    yaw = rng.uniform(-np.pi, np.pi)
    pitch, roll = np.deg2rad(rng.uniform(-max_deg, max_deg, 2)) * 0.3
    return Rotation.from_euler("yxz", [yaw, pitch, roll]).as_matrix()


def _segments(rng: np.random.Generator, R: np.ndarray, per_dir: int = 40, outliers: int = 30, noise_px=0.5):
    """Projected 3-D segments parallel to the columns of R, in front of the camera, plus random clutter."""
    segs = []
    for k in range(3):
        n_made = 0
        while n_made < per_dir:
            p = np.array([rng.uniform(-6, 6), rng.uniform(-4, 4), rng.uniform(4, 15)])
            q = p + rng.uniform(0.8, 3.0) * R[:, k]
            if q[2] < 1:
                continue
            a, b = K @ p, K @ q
            a, b = a[:2] / a[2], b[:2] / b[2]
            inside = all(0 <= x[0] < W and 0 <= x[1] < H for x in (a, b))
            if inside and np.hypot(*(a - b)) > 25:
                segs.append(np.concatenate([a, b]) + rng.normal(0, noise_px, 4))
                n_made += 1
    for _ in range(outliers):
        a = rng.uniform([0, 0], [W, H])
        segs.append(np.concatenate([a, a + rng.uniform(-60, 60, 2)]))
    return LineSegments(np.asarray(segs))


def test_angular_errors_match_up_to_sign_and_order():
    gt = np.eye(3)
    est = np.stack([-gt[:, 2], gt[:, 0], gt[:, 1]], axis=1)  # permuted, one flipped
    np.testing.assert_allclose(angular_errors_deg(est, gt), 0.0, atol=1e-6)
    tilt = np.deg2rad(2.0)
    est2 = est.copy()
    est2[:, 1] = [np.cos(tilt), np.sin(tilt), 0]
    np.testing.assert_allclose(angular_errors_deg(est2, gt), [2.0, 0, 0], atol=1e-6)
    # fewer estimates than ground-truth directions: the unmatched one scores 90 degrees
    assert sorted(angular_errors_deg(gt[:, :2], gt)) == [0, 0, 90]


def test_area_under_recall_definition():
    e = np.array([0.0, 5.0, 10.0, 20.0])
    assert area_under_recall(e, 10.0) == pytest.approx((1 + 0.5 + 0 + 0) / 4)
    # = (1/theta) * integral of the empirical recall curve, numerically
    grid = np.linspace(0, 10, 200001)
    recall = (e[None, :] <= grid[:, None]).mean(axis=1)
    assert area_under_recall(e, 10.0) == pytest.approx(np.trapezoid(recall, grid) / 10, abs=1e-4)
    acc = vp_accuracy([np.array([1.0, 2.0, 3.0]), np.array([0.5, 40.0, 0.0])])
    assert acc.n_images == 2 and acc.n_directions == 6 and acc.median_error_deg == pytest.approx(1.5)
    assert acc.aa3 < acc.aa5 < acc.aa10 < 100
    with pytest.raises(ConfigError):
        area_under_recall(np.array([]), 10)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_manhattan_frame_recovered_from_synthetic_segments(seed):
    rng = np.random.default_rng(seed)
    R = _rotation(rng)
    segs = _segments(rng, R)
    est = ManhattanVPEstimator(focal_px=F, cx_px=CX, cy_px=CY)
    frame = est.estimate(segs, rng=np.random.default_rng(seed))
    assert frame
    assert np.max(angular_errors_deg(frame.directions, R)) < 0.5
    assert np.abs(frame.directions[1, 0]) > 0.8  # column 0 is the vertical
    inl = frame.labels >= 0
    assert inl[:120].mean() > 0.9 and inl[120:].mean() < 0.5  # clutter mostly rejected
    ortho = ManhattanVPEstimator(focal_px=F, cx_px=CX, cy_px=CY, orthogonal=True).estimate(segs)
    np.testing.assert_allclose(ortho.directions.T @ ortho.directions, np.eye(3), atol=1e-9)


def test_synthetic_manhattan_image_through_lsd(rng):
    import cv2

    R = _rotation(rng)
    segs = _segments(rng, R, per_dir=25, outliers=0, noise_px=0.0)
    img = np.full((H, W), 200, np.uint8)
    for u0, v0, u1, v1 in segs.endpoints:
        cv2.line(img, (int(round(u0)), int(round(v0))), (int(round(u1)), int(round(v1))), 30, 2, cv2.LINE_AA)
    est = ManhattanVPEstimator(focal_px=F, cx_px=CX, cy_px=CY)
    frame, found = est.estimate_image(img, rng=rng)
    assert len(found) >= 40
    assert np.max(angular_errors_deg(frame.directions, R)) < 1.5


def test_fit_direction_and_bearing():
    d = np.array([0.6, 0.0, 0.8])
    segs = LineSegments(np.array([[100, 100, 100 + 60 * 0.6, 100], [100, 300, 150, 290], [50, 50, 90, 40]]))
    n = interpretation_normals(segs, K)
    assert n.shape == (3, 3)
    # build segments exactly towards the VP of d
    vp = (K @ d)[:2] / (K @ d)[2]
    pts = np.array([[10, 10], [600, 450], [30, 400], [500, 20]], float)
    lines = LineSegments(np.hstack([pts, pts + 0.3 * (vp - pts)]))
    v = fit_vanishing_direction(interpretation_normals(lines, K))
    assert angular_errors_deg(v[:, None], d[:, None])[0] < 1e-6
    assert vanishing_direction_bearing_rad(d) == pytest.approx(np.arctan2(0.6, 0.8))
    assert vanishing_direction_bearing_rad(-d) == pytest.approx(np.arctan2(0.6, 0.8))


def test_estimator_errors():
    est = ManhattanVPEstimator(focal_px=F, cx_px=CX, cy_px=CY)
    with pytest.raises(ConfigError, match="at least"):
        est.estimate(LineSegments(np.array([[0, 0, 10, 10.0]])))
    with pytest.raises(ConfigError, match="focal_px"):
        ManhattanVPEstimator(focal_px=0, cx_px=CX, cy_px=CY)
    with pytest.raises(ConfigError, match="finite"):
        LineSegments(np.array([[0, 0, np.nan, 1.0]]))
    assert len(SegmentDetector().detect(np.zeros((50, 60), np.uint8))) == 0


def test_york_ground_truth_flip_and_a_few_images(require_dataset):
    from visnav.datasets.york import iter_york, load_york_camera

    folder = require_dataset("YorkUrbanDB")
    cam = load_york_camera(folder)
    assert cam.focal_px == pytest.approx(674.9, abs=0.1)
    est = ManhattanVPEstimator(focal_px=cam.focal_px, cx_px=cam.cx_px, cy_px=cam.cy_px)
    errors = []
    for item in iter_york(folder, limit=3):
        # the loader's y flip makes the hand-labelled segments meet their ground-truth directions
        n = interpretation_normals(LineSegments(item.lines), cam.K)
        resid = np.degrees(np.arcsin(np.abs(np.sum(n * item.directions[:, item.line_vp].T, axis=1))))
        assert np.median(resid) < 0.5
        frame, _ = est.estimate_image(item.image, rng=np.random.default_rng(0))
        errors.append(angular_errors_deg(frame.directions, item.directions))
    acc = vp_accuracy(errors)
    assert acc.n_images == 3 and acc.median_error_deg < 2.0 and acc.aa10 > 80.0


def test_york_loader_errors(tmp_path):
    from visnav.datasets.york import load_york_camera, york_image_names

    with pytest.raises(DataNotFoundError):
        york_image_names(tmp_path / "nope")
    with pytest.raises(DataNotFoundError, match="cameraParameters"):
        load_york_camera(tmp_path)


def _main(args: list[str]) -> int:
    from visnav.cli import main

    with pytest.raises(SystemExit) as info:
        main(args)
    return int(info.value.code)


def test_cli_vanishing_points_writes_metrics(require_dataset, tmp_path, capsys):
    folder = require_dataset("YorkUrbanDB")
    assert (
        _main(["eval", "vanishing-points", "--york", str(folder), "--limit", "2", "--out", str(tmp_path)])
        == 0
    )
    m = json.loads((tmp_path / "metrics.json").read_text())
    for key in ("aa3", "aa5", "aa10", "median_error_deg", "n_images"):
        assert key in m
    assert m["n_images"] == 2 and (tmp_path / "report.html").is_file() and (tmp_path / "recall.png").is_file()
    assert "aa10" in capsys.readouterr().out
    sky = m["skyline_vs_manhattan"]  # the localiser's skyline detector, scored beside the Manhattan one
    assert sky["n_horizontal_directions"] == 4 and 0 <= sky["skyline_aa10"] <= 100
    assert sky["manhattan_aa10"] > 50  # the Manhattan frame finds the horizontal directions of York


def test_skyline_vp_bearing_uses_the_tilt():
    """A horizontal direction seen by a tilted camera: the level-frame bearing is recovered from the
    tilt (as the ground-truth vertical gives it), a wrong tilt gives another bearing."""
    from visnav.pipelines.vision_eval import _bearing_errors_deg, _tilt_from_vertical
    from visnav.vision.stereo import CameraTilt

    tilt = CameraTilt(np.deg2rad(4.0), np.deg2rad(-6.0))
    vertical = tilt.R @ np.array([0.0, 1.0, 0.0])
    est = _tilt_from_vertical(vertical)
    assert est.pitch_rad == pytest.approx(tilt.pitch_rad, abs=1e-9)
    assert est.roll_rad == pytest.approx(tilt.roll_rad, abs=1e-9)
    d_level = np.array([np.cos(0.7), 0.0, np.sin(0.7)])
    gt = (tilt.R @ d_level)[:, None]
    assert _bearing_errors_deg(np.array([0.7]), gt, est)[0] < 1e-6
    assert _bearing_errors_deg(np.array([0.7]), gt, CameraTilt())[0] > 0.2


def test_cli_stereo_refuses_mismatched_sizes_and_bad_options(tmp_path, capsys):
    import cv2

    rng = np.random.default_rng(0)
    cv2.imwrite(str(tmp_path / "l.png"), (rng.random((40, 60)) * 255).astype(np.uint8))
    cv2.imwrite(str(tmp_path / "r.png"), (rng.random((40, 64)) * 255).astype(np.uint8))
    cv2.imwrite(str(tmp_path / "gt.png"), np.full((40, 60), 32, np.uint8))
    base = [
        "eval",
        "stereo",
        "--left",
        str(tmp_path / "l.png"),
        "--right",
        str(tmp_path / "r.png"),
        "--gt",
        str(tmp_path / "gt.png"),
        "--out",
        str(tmp_path / "run"),
    ]
    assert _main([*base, "--scale", "16"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("visnav: error:") and "differs from the left image" in err and err.count("\n") == 1
    assert _main(base) == 2 and "--scale" in capsys.readouterr().err
    assert _main([*base, "--scale", "16", "--method", "fast"]) == 2 and "--method" in capsys.readouterr().err
    assert _main(["eval", "stereo", "--pair", str(tmp_path / "missing")]) == 2


def test_cli_stereo_on_tsukuba(require_dataset, tmp_path):
    folder = require_dataset("middlebury_tsukuba")
    args = [
        "eval",
        "stereo",
        "--left",
        str(folder / "left.png"),
        "--right",
        str(folder / "right.png"),
        "--gt",
        str(folder / "groundtruth.png"),
        "--scale",
        "16",
        "--method",
        "both",
        "--out",
        str(tmp_path),
    ]
    assert _main(args) == 0
    m = json.loads((tmp_path / "metrics.json").read_text())
    assert {"bad1_pct", "density_pct", "ms_per_pair"} <= set(m) and set(m["methods"]) == {"bm", "sgbm"}
    assert m["num_disparities"] == 16 and m["methods"]["sgbm"]["bad1_pct"] < 7.0
    assert (tmp_path / "disparity.png").is_file() and (tmp_path / "report.html").is_file()
