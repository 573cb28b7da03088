"""Real-image evaluation of the vision layer: SAD stereo vs SGBM, and vanishing points on York Urban.

* :func:`evaluate_stereo` / :func:`run_stereo_eval`: bad-pixel rate (``|d - d_gt| > 1 px``, known
  ground truth, 10 px border ignored), density and time per pair for StereoBM (SAD, the paper's
  matcher) and StereoSGBM on one :class:`~visnav.datasets.middlebury.StereoPair`.
* :func:`evaluate_york` / :func:`run_vp_eval`: Manhattan vanishing directions from LSD segments with
  the database's calibration; matched angular errors and AA@3/5/10 (:mod:`visnav.eval.vanishing_metrics`).

Fixed settings for every pair / image (nothing tuned per image):

* BM: ``SADStereo(num_disparities=N, block_size=9)`` (texture 10, uniqueness 15, x-Sobel cap 31);
* SGBM: ``SGBMStereo(num_disparities=N)``: block 3, full 8-path ("hh"), colour, P1 = 8*3*9, P2 = 32*3*9,
  uniqueness 10, speckle window 100 / range 2, left-right check 1 px;
* ``N`` = the smallest multiple of 16 above the largest ground-truth disparity (the search range a
  Middlebury submission is given), unless set;
* VP: ``ManhattanVPEstimator`` defaults, LSD segments >= 20 px, seed 0.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from visnav.datasets.middlebury import StereoPair
from visnav.datasets.york import iter_york, load_york_camera
from visnav.errors import ConfigError
from visnav.eval import Report
from visnav.eval.plots import save_figure
from visnav.eval.stereo_metrics import StereoMetrics, bad_pixel_rate
from visnav.eval.vanishing_metrics import angular_errors_deg, vp_accuracy
from visnav.pipelines.odometry import StageCallback, ignore_stage
from visnav.vision.lines import SegmentDetector
from visnav.vision.stereo import DisparityMap, SADStereo, SGBMStereo, sad_disparity_reference
from visnav.vision.vanishing import ManhattanVPEstimator

__all__ = [
    "METHODS",
    "StereoResult",
    "default_num_disparities",
    "evaluate_stereo",
    "evaluate_york",
    "run_stereo_eval",
    "run_vp_eval",
]

METHODS = ("bm", "sgbm", "numpy")


@dataclass(frozen=True)
class StereoResult:
    """One matcher on one pair."""

    method: str
    disparity: DisparityMap
    metrics: StereoMetrics
    ms_per_pair: float

    def to_dict(self) -> dict[str, Any]:
        return {"method": self.method, "ms_per_pair": self.ms_per_pair, **self.metrics.to_dict()}


def default_num_disparities(max_disparity_px: float) -> int:
    """Smallest multiple of 16 strictly above the largest disparity."""
    return int(16 * (np.floor(max_disparity_px / 16.0) + 1))


def _matcher(method: str, n: int, block_size: int):
    if method == "bm":
        return SADStereo(num_disparities=n, block_size=block_size).compute
    if method == "sgbm":
        return SGBMStereo(num_disparities=n).compute
    if method == "numpy":
        return lambda left, right: sad_disparity_reference(left, right, n, block_size)
    raise ConfigError(f"method ({method!r}) must be one of {', '.join(METHODS)}")


def _timed(fn, left: NDArray, right: NDArray, repeats: int) -> tuple[DisparityMap, float]:
    out = fn(left, right)  # warm-up (allocations, OpenCV thread pool)
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        out = fn(left, right)
        times.append(time.perf_counter() - t0)
    return out, 1e3 * float(np.median(times))


def evaluate_stereo(
    pair: StereoPair,
    methods: Sequence[str] = ("bm", "sgbm"),
    *,
    num_disparities: int | None = None,
    block_size: int = 9,
    repeats: int = 3,
    border_px: int = 10,
) -> list[StereoResult]:
    """Run each matcher on ``pair`` and score it; time = median of ``repeats`` runs after a warm-up."""
    if not methods:
        raise ConfigError("at least one stereo method is needed")
    if repeats < 1:
        raise ConfigError(f"repeats ({repeats}) must be >= 1")
    n = default_num_disparities(pair.max_disparity_px) if num_disparities is None else num_disparities
    out = []
    for method in methods:
        fn = _matcher(method, n, block_size)
        dm, ms = _timed(fn, pair.left, pair.right, repeats if method != "numpy" else 1)
        out.append(
            StereoResult(
                method, dm, bad_pixel_rate(dm, pair.disparity, known=pair.known, border_px=border_px), ms
            )
        )
    return out


def _disparity_figure(path: Path, pair: StereoPair, results: Sequence[StereoResult]) -> Path:
    from matplotlib.figure import Figure

    panels = [("ground truth", np.where(pair.known, pair.disparity, np.nan))]
    panels += [(r.method, np.where(r.disparity.valid, r.disparity.disparity, np.nan)) for r in results]
    fig = Figure(figsize=(3.2 * len(panels), 3.0))
    vmax = max(pair.max_disparity_px, 1.0)
    for k, (title, img) in enumerate(panels):
        ax = fig.add_subplot(1, len(panels), k + 1)
        ax.imshow(img, cmap="viridis", vmin=0, vmax=vmax)  # NaN (no value) drawn blank, display only
        ax.set_title(title)
        ax.set_axis_off()
    return save_figure(path, fig)


def run_stereo_eval(
    folder: Path,
    pair: StereoPair,
    report: Report,
    *,
    methods: Sequence[str] = ("bm", "sgbm"),
    num_disparities: int | None = None,
    block_size: int = 9,
    repeats: int = 3,
    on_stage: StageCallback = ignore_stage,
) -> dict[str, Any]:
    """Evaluate, write ``disparity.png`` into ``folder``, add a report section, return the metrics.

    Top-level ``bad1_pct``, ``density_pct``, ``ms_per_pair`` are those of the first method; every
    method's scores are under ``methods``.
    """
    on_stage(f"matching {pair.name}")
    results = evaluate_stereo(
        pair, methods, num_disparities=num_disparities, block_size=block_size, repeats=repeats
    )
    on_stage("writing figures")
    _disparity_figure(folder / "disparity.png", pair, results)
    n = default_num_disparities(pair.max_disparity_px) if num_disparities is None else num_disparities
    h, w = pair.shape
    first = results[0]
    metrics: dict[str, Any] = {
        "pair": pair.name,
        "width_px": w,
        "height_px": h,
        "num_disparities": n,
        "block_size": block_size,
        "bad1_pct": first.metrics.bad1_pct,
        "bad1_all_pct": first.metrics.bad1_all_pct,
        "density_pct": first.metrics.density_pct,
        "ms_per_pair": first.ms_per_pair,
        "methods": {r.method: r.to_dict() for r in results},
    }
    report.add_section(
        f"Stereo: {pair.name} ({w}x{h}, {n} disparities)",
        "bad1: |d - d_gt| > 1 px among valid estimates with known ground truth, 10 px border ignored; "
        "bad1_all counts holes as bad; density: valid estimates among known pixels.",
    )
    report.add_table(
        ["method", "bad1 %", "bad1_all %", "density %", "MAE px", "ms / pair"],
        [
            [
                r.method,
                r.metrics.bad1_pct,
                r.metrics.bad1_all_pct,
                r.metrics.density_pct,
                r.metrics.mae_px,
                r.ms_per_pair,
            ]
            for r in results
        ],
    )
    report.add_image("disparity.png", "ground truth and estimated disparity (blank: unknown / invalid)")
    return metrics


def evaluate_york(
    york_dir: str | Path,
    *,
    limit: int | None = None,
    seed: int = 0,
    split: str = "present",
    estimator: ManhattanVPEstimator | None = None,
    detector: SegmentDetector | None = None,
    on_image: StageCallback = ignore_stage,
) -> tuple[list[dict[str, Any]], dict[str, Any]]:
    """Per-image rows (name, errors, ms, segments, directions) and the pooled accuracy (dict)."""
    cam = load_york_camera(york_dir)
    est = estimator or ManhattanVPEstimator(focal_px=cam.focal_px, cx_px=cam.cx_px, cy_px=cam.cy_px)
    det = detector or SegmentDetector()
    rows: list[dict[str, Any]] = []
    for k, item in enumerate(iter_york(york_dir, limit, split)):
        on_image(f"vanishing points {item.name}")
        rng = np.random.default_rng([seed, k])
        t0 = time.perf_counter()
        frame, segs = est.estimate_image(item.image, rng, det)
        ms = 1e3 * (time.perf_counter() - t0)
        err = angular_errors_deg(frame.directions, item.directions)
        rows.append(
            {
                "name": item.name,
                "errors_deg": err,
                "mean_error_deg": float(err.mean()),
                "ms": ms,
                "n_segments": len(segs),
                "directions": frame.directions,
            }
        )
        if k == 0:  # keep one image's segments for the report figure
            rows[0].update(image=item.image, segments=segs.endpoints, labels=frame.labels)
    if not rows:
        raise ConfigError(f"no images evaluated in {york_dir}")
    acc = vp_accuracy([r["errors_deg"] for r in rows]).to_dict()
    acc["ms_per_image"] = float(np.mean([r["ms"] for r in rows]))
    return rows, acc


def _segments_figure(path: Path, image: NDArray, segments: NDArray, labels: NDArray) -> Path:
    from matplotlib.collections import LineCollection
    from matplotlib.figure import Figure

    fig = Figure(figsize=(6.4, 4.8))
    ax = fig.add_subplot(1, 1, 1)
    ax.imshow(image)
    colours = {-1: "0.6", 0: "tab:blue", 1: "tab:red", 2: "tab:green"}
    for k, colour in colours.items():
        sel = labels == k
        if sel.any():
            ax.add_collection(
                LineCollection(
                    segments[sel].reshape(-1, 2, 2), colors=colour, linewidths=1.5 if k >= 0 else 0.7
                )
            )
    ax.set_axis_off()
    return save_figure(path, fig)


def _recall_figure(path: Path, errors: NDArray) -> Path:
    from matplotlib.figure import Figure

    e = np.sort(errors)
    fig = Figure(figsize=(4.5, 3.2))
    ax = fig.add_subplot(1, 1, 1)
    ax.step(np.concatenate([[0], e]), np.arange(e.size + 1) / e.size, where="post")
    ax.set_xlim(0, 10)
    ax.set_ylim(0, 1)
    ax.set_xlabel("angular error [deg]")
    ax.set_ylabel("recall")
    ax.grid(True, alpha=0.3)
    return save_figure(path, fig)


def run_vp_eval(
    folder: Path,
    york_dir: str | Path,
    report: Report,
    *,
    limit: int | None = None,
    seed: int = 0,
    split: str = "present",
    on_stage: StageCallback = ignore_stage,
) -> dict[str, Any]:
    """Evaluate York Urban, write ``recall.png``, add a report section, return the metrics."""
    rows, acc = evaluate_york(york_dir, limit=limit, seed=seed, split=split, on_image=on_stage)
    errors = np.concatenate([r["errors_deg"] for r in rows])
    _recall_figure(folder / "recall.png", errors)
    first = rows[0]
    _segments_figure(folder / "segments.png", first["image"], first["segments"], first["labels"])
    report.add_section(
        f"Vanishing points: York Urban ({acc['n_images']} images)",
        "Matched angular error per ground-truth direction (Hungarian, sign-free); "
        "AA@t = area under the recall curve up to t degrees, divided by t.",
    )
    report.add_metrics(
        {k: acc[k] for k in ("aa3", "aa5", "aa10", "median_error_deg", "n_images", "ms_per_image")}
    )
    report.add_table(
        ["image", "err 1 deg", "err 2 deg", "err 3 deg", "segments", "ms"],
        [[r["name"], *r["errors_deg"], r["n_segments"], r["ms"]] for r in rows],
    )
    report.add_image("recall.png", "recall of matched directions vs angular error")
    report.add_image(
        "segments.png",
        f"{first['name']}: LSD segments by vanishing direction "
        "(blue: vertical, red/green: horizontal, grey: outliers)",
    )
    per_image = [
        {
            "name": r["name"],
            "errors_deg": r["errors_deg"],
            "ms": r["ms"],
            "n_segments": r["n_segments"],
            "directions": r["directions"],
        }
        for r in rows
    ]
    sky = evaluate_york_skyline(york_dir, limit=limit, split=split, seed=seed)
    report.add_section(
        "Skyline vanishing points (the localiser's detector) beside the Manhattan estimator",
        "Per ground-truth horizontal direction, the bearing error (level frame, tilt from the ground-truth "
        "vertical) of the nearest detected direction; a direction not found scores 0.",
    )
    report.add_table(
        ["detector", "AA@3", "AA@5", "AA@10", "found", "median error (found) deg"],
        [
            [
                n,
                sky[f"{n}_aa3"],
                sky[f"{n}_aa5"],
                sky[f"{n}_aa10"],
                sky[f"{n}_found_fraction"],
                sky[f"{n}_median_error_deg_found"],
            ]
            for n in ("skyline", "manhattan")
        ],
    )
    return {
        **acc,
        "york_dir": str(york_dir),
        "seed": seed,
        "per_image": per_image,
        "skyline_vs_manhattan": sky,
    }


# ----------------------------------------------------------------------------- skyline vanishing points
def _tilt_from_vertical(vertical: NDArray) -> Any:
    """The :class:`~visnav.vision.stereo.CameraTilt` whose level frame has ``vertical`` (camera frame, y
    down) as its y axis: what an IMU would give the localiser."""
    from visnav.vision.stereo import CameraTilt

    v = np.asarray(vertical, dtype=float)
    v = v / np.linalg.norm(v) * (1.0 if v[1] >= 0 else -1.0)  # pointing down
    # R e_y = v with R = Rz(roll) Rx(pitch): v = (sin r cos p, cos r cos p, -sin p)
    pitch = float(np.arcsin(np.clip(-v[2], -1.0, 1.0)))
    roll = float(np.arctan2(v[0], v[1]))
    return CameraTilt(pitch, roll)


def _bearing_errors_deg(theta_vp: NDArray, gt_dirs: NDArray, tilt: Any) -> NDArray[np.float64]:
    """Per ground-truth horizontal direction: the smallest bearing error of any skyline vanishing point
    (``inf`` when there is none), bearings taken in the level frame, modulo 180 deg."""
    out = []
    for k in range(gt_dirs.shape[1]):
        lev = tilt.R.T @ gt_dirs[:, k]
        gt = np.arctan2(lev[2], lev[0]) % np.pi
        if theta_vp.size == 0:
            out.append(np.inf)
            continue
        d = np.abs((theta_vp - gt + np.pi / 2) % np.pi - np.pi / 2)
        out.append(float(np.rad2deg(d.min())))
    return np.array(out)


def evaluate_york_skyline(
    york_dir: str | Path, *, limit: int | None = None, split: str = "present", seed: int = 0
) -> dict[str, Any]:
    """The localiser's skyline vanishing points (:class:`~visnav.vision.skyline.SkylineDetector`, the
    detector of :mod:`visnav.localization.frontend`, no disparity) on York Urban, beside the Manhattan
    estimator, scored alike: per ground-truth *horizontal* direction (the two not closest to the image
    vertical), the bearing error in the level frame of the nearest detected direction (a direction not
    found counts as an error beyond every threshold), AA@3/5/10 over them. The camera tilt comes from the
    ground-truth vertical direction, as an IMU would give it to the localiser."""
    from visnav.eval.vanishing_metrics import area_under_recall
    from visnav.vision.skyline import SkylineDetector
    from visnav.vision.stereo import StereoCamera

    cam = load_york_camera(york_dir)
    stereo_cam = StereoCamera(cam.focal_px, 1.0, cam.cx_px, cam.cy_px, 640, 480)
    sky = SkylineDetector(stereo_cam)
    est = ManhattanVPEstimator(focal_px=cam.focal_px, cx_px=cam.cx_px, cy_px=cam.cy_px)
    det = SegmentDetector()
    sky_err, man_err, rows = [], [], []
    n_vp = 0
    for k, item in enumerate(iter_york(york_dir, limit, split)):
        gt = item.directions
        vert = int(np.argmax(np.abs(gt[1])))
        tilt = _tilt_from_vertical(gt[:, vert])
        horiz = gt[:, [i for i in range(3) if i != vert]]
        t0 = time.perf_counter()
        res = sky.detect(item.image, None, tilt)
        ms = 1e3 * (time.perf_counter() - t0)
        th = np.array([v.theta_vp_rad for v in res.vanishing_points])
        n_vp += th.size
        e_sky = _bearing_errors_deg(th, horiz, tilt)
        frame, _ = est.estimate_image(item.image, np.random.default_rng([seed, k]), det)
        man_th = []
        for j in range(3):
            lev = tilt.R.T @ frame.directions[:, j]
            if abs(lev[1]) < 0.7:  # horizontal directions of the Manhattan frame
                man_th.append(np.arctan2(lev[2], lev[0]) % np.pi)
        e_man = _bearing_errors_deg(np.array(man_th), horiz, tilt)
        sky_err.append(e_sky)
        man_err.append(e_man)
        rows.append(
            {
                "name": item.name,
                "skyline_errors_deg": [x if np.isfinite(x) else None for x in e_sky.tolist()],
                "skyline_vps": int(th.size),
                "manhattan_errors_deg": [x if np.isfinite(x) else None for x in e_man.tolist()],
                "skyline_ms": ms,
                "sky_fraction": float(res.sky.mean()),
            }
        )
    if not rows:
        raise ConfigError(f"no images evaluated in {york_dir}")
    es, em = np.concatenate(sky_err), np.concatenate(man_err)
    big = 1e9
    out: dict[str, Any] = {
        "n_images": len(rows),
        "n_horizontal_directions": int(es.size),
        "skyline_vps_detected": n_vp,
        "per_image": rows,
    }
    for name, e in (("skyline", es), ("manhattan", em)):
        f = np.where(np.isfinite(e), e, big)
        out[f"{name}_aa3"] = 100 * area_under_recall(f, 3.0)
        out[f"{name}_aa5"] = 100 * area_under_recall(f, 5.0)
        out[f"{name}_aa10"] = 100 * area_under_recall(f, 10.0)
        out[f"{name}_found_fraction"] = float(np.isfinite(e).mean())
        out[f"{name}_median_error_deg_found"] = (
            float(np.median(e[np.isfinite(e)])) if np.isfinite(e).any() else float("nan")
        )
    return out
