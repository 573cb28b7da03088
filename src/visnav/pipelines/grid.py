"""Occupancy grids from recorded laser logs, and how well they agree with a published map.

:func:`run_carmen_grid` builds the log-odds grid of :mod:`visnav.maps.occupancy` from a CARMEN log
placed at its (SLAM-corrected) laser poses and writes ``grid.png``, ``grid.npy``, ``metrics.json``
and ``report.html``; when the log's folder holds the published map (``<stem>.png`` beside
``<stem>.log.gz``) the report shows it beside ours and :func:`compare_with_published` scores them.

The published maps come without a scale or origin (Intel's is a 199 x 200 thumbnail), so the
comparison estimates both:

1. occupied cells of both maps as binary images (published: pixels darker than its unknown grey);
2. initial scale from the ratio of the robust (1st-99th percentile) bounding boxes of the occupied
   pixels, our map resampled to that scale (area averaging), the four 90-degree rotations tried;
3. refinement by ECC (Evangelidis and Psarakis, IEEE PAMI 2008, ``cv2.findTransformECC``) with an
   affine motion on the Gaussian-blurred images; the rotation with the highest ECC correlation wins;
4. scores on the published pixel grid, with a distance tolerance of ``tolerance_px`` published pixels:
   *precision* = share of our occupied pixels within the tolerance of a published occupied pixel,
   *recall* = share of published occupied pixels within the tolerance of ours, and their F1. As a
   floor, the same precision after shifting our aligned map by 10 pixels (what a map with the same
   density but the wrong layout scores).
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from visnav.datasets.carmen import CarmenLog, load_carmen
from visnav.errors import ConfigError, DataFormatError
from visnav.eval import Report
from visnav.io import atomic_write_bytes, save_json
from visnav.maps.occupancy import OccupancyGrid
from visnav.pipelines.odometry import StageCallback, ignore_stage

__all__ = [
    "MapAgreement", "build_carmen_grid", "compare_with_published", "published_map_for", "run_bag_grid",
    "run_carmen_grid",
]

PUBLISHED_OCCUPIED_BELOW = 200
"""Published CARMEN maps: free 255, unknown 230, walls dark; pixels darker than this are occupied."""


@dataclass(frozen=True)
class MapAgreement:
    """How our occupied cells overlap a published map after alignment (module notes).

    Attributes
    ----------
    rotation_k90 : int, our map was rotated by ``90 * rotation_k90`` degrees before the fit.
    scale_px_per_cell : float, published pixels per our cell (from the fitted affine, mean of axes).
    published_resolution_m : float, implied size of a published pixel, metres.
    residual_rotation_deg : float, rotation left in the fitted affine.
    ecc : float, ECC correlation coefficient of the blurred binary maps at the optimum.
    precision, recall, f1 : float, at ``tolerance_px``.
    tolerance_px : float
    shifted_precision : float, precision of our map shifted by 10 published pixels (the floor).
    n_ours_px, n_published_px : int, occupied pixels compared.
    warp : ndarray of shape (2, 3), published pixel -> pixel of our rescaled map (ECC's convention).
    """

    rotation_k90: int
    scale_px_per_cell: float
    published_resolution_m: float
    residual_rotation_deg: float
    ecc: float
    precision: float
    recall: float
    f1: float
    tolerance_px: float
    shifted_precision: float
    n_ours_px: int
    n_published_px: int
    warp: NDArray[np.float64]
    aligned_ours: NDArray[np.bool_]

    def as_dict(self) -> dict[str, Any]:
        out = {k: getattr(self, k) for k in self.__dataclass_fields__ if k not in ("warp", "aligned_ours")}
        out["warp"] = self.warp.tolist()
        return out


def published_map_for(log_path: str | Path) -> Path | None:
    """``<stem>.png`` beside a ``<stem>.log[.gz]`` file, if it exists."""
    p = Path(log_path)
    stem = p.name.removesuffix(".gz").removesuffix(".log")
    png = p.with_name(stem + ".png")
    return png if png.is_file() else None


def build_carmen_grid(
    log: CarmenLog,
    *,
    resolution_m: float = 0.1,
    max_range_m: float = 3.0,
    clear_beyond_max_range: bool = False,
    every_n_scans: int = 1,
    traversal: str = "rays",
) -> OccupancyGrid:
    """The occupancy grid of ``log``'s scans placed at its laser poses."""
    grid = OccupancyGrid(
        resolution_m=resolution_m, max_range_m=max_range_m, clear_beyond_max_range=clear_beyond_max_range,
        traversal=traversal,
    )
    return grid.integrate_scans(log.scans, log.laser_poses, every_n_scans=every_n_scans)


def _robust_bbox(mask: NDArray[np.bool_]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """``([x_lo, x_hi], [y_lo, y_hi])`` of the true pixels, 1st to 99th percentile, pixels."""
    r, c = np.nonzero(mask)
    return np.percentile(c, [1, 99]), np.percentile(r, [1, 99])


def compare_with_published(
    occupied_image: NDArray[np.bool_],
    published_grey: NDArray[np.uint8],
    *,
    resolution_m: float,
    tolerance_px: float = 1.0,
) -> MapAgreement:
    """Align our occupied cells to a published map and score the overlap (module notes).

    Parameters
    ----------
    occupied_image : ndarray of shape (rows, cols), bool
        Our occupied cells in image orientation (row 0 at the top, +y up), e.g.
        ``grid.occupied()[::-1]``.
    published_grey : ndarray of shape (H, W), uint8
        The published map, grey.
    resolution_m : float
        Our cell size, metres.
    tolerance_px : float, default=1.0
        Distance tolerance in published pixels.

    Raises
    ------
    ConfigError
        One of the maps has no occupied pixel, or no rotation could be aligned.
    """
    import cv2

    pub = (np.asarray(published_grey) < PUBLISHED_OCCUPIED_BELOW).astype(np.float32)
    ours0 = np.asarray(occupied_image, dtype=bool)
    if not pub.any() or not ours0.any():
        raise ConfigError("cannot compare maps: one of them has no occupied cell")
    px, py = _robust_bbox(pub > 0)
    blur = 1.5
    pub_blur = cv2.GaussianBlur(pub, (0, 0), blur)
    criteria = (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 200, 1e-6)
    best: tuple[float, int, Any, Any] | None = None
    for k in range(4):
        ours = np.ascontiguousarray(np.rot90(ours0, k)).astype(np.float32)
        ox, oy = _robust_bbox(ours > 0)
        s = 0.5 * ((px[1] - px[0]) / max(ox[1] - ox[0], 1.0) + (py[1] - py[0]) / max(oy[1] - oy[0], 1.0))
        scaled = cv2.resize(ours, None, fx=s, fy=s, interpolation=cv2.INTER_AREA)
        sx, sy = _robust_bbox(scaled > 0.2)
        warp = np.array([[1, 0, sx.mean() - px.mean()], [0, 1, sy.mean() - py.mean()]], np.float32)
        try:
            cc, warp = cv2.findTransformECC(  # type: ignore[call-overload]
                pub_blur, cv2.GaussianBlur(scaled, (0, 0), blur), warp, cv2.MOTION_AFFINE, criteria, None, 1
            )
        except cv2.error:  # ECC diverged for this rotation: it is not the right one
            continue
        if best is None or cc > best[0]:
            best = (float(cc), k, warp, scaled)
    if best is None:
        raise ConfigError("could not align our map with the published map (ECC failed for every rotation)")
    cc, k, warp, scaled = best
    h, w = pub.shape
    aligned = cv2.warpAffine(scaled, warp, (w, h), flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP) > 0.2
    d_pub = cv2.distanceTransform((pub == 0).astype(np.uint8), cv2.DIST_L2, 3)
    d_ours = cv2.distanceTransform((~aligned).astype(np.uint8), cv2.DIST_L2, 3)
    precision = float((d_pub[aligned] <= tolerance_px).mean()) if aligned.any() else 0.0
    recall = float((d_ours[pub > 0] <= tolerance_px).mean())
    shifted = np.roll(aligned, (10, 10), axis=(0, 1))
    shifted_precision = float((d_pub[shifted] <= tolerance_px).mean()) if shifted.any() else 0.0
    # warp: pub -> scaled-ours; scaled-ours = s * ours, so ours cells per pub px = |A| / s
    A = warp[:, :2].astype(float)
    s_total = np.sqrt(abs(np.linalg.det(A)))  # scaled-ours px per published px
    s_fit = scaled.shape[1] / ours0.shape[1] if k % 2 == 0 else scaled.shape[1] / ours0.shape[0]
    px_per_cell = float(s_fit / s_total)
    f1 = 2 * precision * recall / (precision + recall) if precision + recall > 0 else 0.0
    return MapAgreement(
        rotation_k90=k,
        scale_px_per_cell=px_per_cell,
        published_resolution_m=float(resolution_m / px_per_cell),
        residual_rotation_deg=float(np.degrees(np.arctan2(A[1, 0] - A[0, 1], A[0, 0] + A[1, 1]))),
        ecc=cc,
        precision=precision,
        recall=recall,
        f1=float(f1),
        tolerance_px=float(tolerance_px),
        shifted_precision=shifted_precision,
        n_ours_px=int(aligned.sum()),
        n_published_px=int((pub > 0).sum()),
        warp=warp.astype(float),
        aligned_ours=aligned,
    )


def _read_grey(path: Path) -> NDArray[np.uint8]:
    import cv2

    img = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
    if img is None:
        raise DataFormatError(path, "not a readable image")
    return np.asarray(img, dtype=np.uint8)


def _overlay_png(folder: Path, agreement: MapAgreement, published: NDArray[np.uint8]) -> Path:
    """Published occupied pixels in blue, ours in red, both in magenta, on white; 3x enlarged."""
    import cv2

    pub = published < PUBLISHED_OCCUPIED_BELOW
    ours = agreement.aligned_ours
    bgr = np.full(pub.shape + (3,), 255, np.uint8)
    bgr[pub] = (200, 60, 0)
    bgr[ours] = (0, 0, 220)
    bgr[pub & ours] = (160, 0, 160)
    big = cv2.resize(bgr, None, fx=3, fy=3, interpolation=cv2.INTER_NEAREST)
    return atomic_write_bytes(folder / "overlay.png", cv2.imencode(".png", big)[1].tobytes())


def _side_by_side(
    folder: Path, grid: OccupancyGrid, published_png: Path | None, title: str, path: Any = None
) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from visnav.eval.plots import save_figure

    n = 2 if published_png is not None else 1
    fig, axes = plt.subplots(1, n, figsize=(6 * n, 6), squeeze=False)
    ax = axes[0, 0]
    ax.imshow(grid.to_image(), cmap="gray", vmin=0, vmax=255, extent=grid.extent_m, interpolation="nearest")
    ax.set_title(f"visnav ({grid.resolution_m * 100:.0f} cm cells, readings < {grid.max_range_m:g} m)")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    if path is not None:
        ax.plot(path.xy[:, 0], path.xy[:, 1], color="tab:orange", linewidth=1.0, label="odometry path")
        ax.legend(loc="best", fontsize="small")
    if published_png is not None:
        ax2 = axes[0, 1]
        ax2.imshow(_read_grey(published_png), cmap="gray", vmin=0, vmax=255, interpolation="nearest")
        ax2.set_title(f"published: {published_png.name}")
        ax2.set_axis_off()
    fig.suptitle(title)
    path = save_figure(folder / "comparison.png", fig)
    plt.close(fig)
    return path


def run_carmen_grid(
    folder: Path,
    log_path: str | Path,
    *,
    resolution_m: float = 0.1,
    max_range_m: float = 3.0,
    clear_beyond_max_range: bool = False,
    every_n_scans: int = 1,
    traversal: str = "rays",
    published: str | Path | None = "auto",
    tolerance_px: float = 1.0,
    on_stage: StageCallback = ignore_stage,
) -> dict[str, Any]:
    """Build the grid of a CARMEN log and write ``grid.png``, ``grid.npy``, ``comparison.png``,
    ``overlay.png`` (with a published map), ``metrics.json`` and ``report.html`` into ``folder``.

    ``published``: ``"auto"`` looks for ``<stem>.png`` beside the log; ``None`` skips the comparison.
    Returns the metrics written to ``metrics.json``.
    """
    folder = Path(folder)
    on_stage("reading the log")
    t0 = time.perf_counter()
    log = load_carmen(log_path)
    t_load = time.perf_counter() - t0
    on_stage("building the grid")
    t0 = time.perf_counter()
    grid = build_carmen_grid(
        log, resolution_m=resolution_m, max_range_m=max_range_m,
        clear_beyond_max_range=clear_beyond_max_range, every_n_scans=every_n_scans, traversal=traversal,
    )
    t_grid = time.perf_counter() - t0
    if grid.n_beams_used_ == 0:
        raise ConfigError(
            f"max_range_m ({max_range_m!r}): no reading of {log_path} is under it (shortest: "
            f"{np.min(log.scans.ranges_m):.3g} m); nothing to map"
        )
    on_stage("writing the grid")
    files = grid.save(folder, "grid")
    pub_path = published_map_for(log_path) if published == "auto" else (
        Path(published) if published is not None else None
    )
    if pub_path is not None and not pub_path.is_file():
        raise ConfigError(f"published map {pub_path} not found")
    metrics: dict[str, Any] = {
        "log": str(log_path),
        "n_scans": len(log),
        "n_scans_dropped": log.n_scans_dropped,
        "beams_per_scan": int(log.scans.angles_rad.size),
        "laser_message": log.laser_message,
        "path_length_m": log.trajectory.path_length_m(),
        "grid": grid.stats(),
        "clear_beyond_max_range": clear_beyond_max_range,
        "traversal": traversal,
        "load_s": t_load,
        "grid_s": t_grid,
        "grid_us_per_beam": 1e6 * t_grid / max(grid.n_beams_used_, 1),
    }
    on_stage("comparing with the published map")
    report = Report(f"visnav grid: {Path(log_path).name}")
    report.add_section("Occupancy grid", (
        f"Log-odds occupancy grid (Thrun et al. 2005, Eq. 9.7; URAI 2006 Sec. 5: 10 cm cells, readings under "
        f"3 m) from {len(log)} scans of {Path(log_path).name} placed at the log's corrected laser poses."
    ))
    if pub_path is not None:
        pub_img = _read_grey(pub_path)
        atomic_write_bytes(folder / "published.png", pub_path.read_bytes())
        agreement = compare_with_published(
            grid.occupied()[::-1], pub_img, resolution_m=resolution_m, tolerance_px=tolerance_px
        )
        metrics["published_map"] = str(pub_path)
        metrics["agreement"] = agreement.as_dict()
        _overlay_png(folder, agreement, pub_img)
    _side_by_side(folder, grid, pub_path, Path(log_path).name)
    report.add_image("comparison.png", "Our grid (left) beside the published map (right).")
    report.add_metrics({k: v for k, v in metrics["grid"].items() if k != "extent_m"}, caption="Grid")
    if pub_path is not None:
        a = metrics["agreement"]
        report.add_image(
            "overlay.png",
            "After alignment (affine ECC): published occupied pixels blue, ours red, both magenta.",
        )
        report.add_metrics(
            {k: a[k] for k in ("precision", "recall", "f1", "tolerance_px", "shifted_precision", "ecc",
                               "published_resolution_m", "residual_rotation_deg", "rotation_k90")},
            caption="Agreement of occupied cells with the published map (module visnav.pipelines.grid)",
        )
    report.add_metrics({"load_s": t_load, "grid_s": t_grid, "grid_us_per_beam": metrics["grid_us_per_beam"]},
                       caption="Time")
    metrics["files"] = {k: str(v) for k, v in files.items()}
    save_json(folder / "metrics.json", metrics)
    report.write(folder / "report.html")
    return metrics


def run_bag_grid(
    folder: Path,
    source: Any,
    *,
    resolution_m: float = 0.1,
    max_range_m: float = 3.0,
    clear_beyond_max_range: bool = False,
    every_n_scans: int = 1,
    traversal: str = "rays",
    on_stage: StageCallback = ignore_stage,
    log: Any = None,
) -> dict[str, Any]:
    """The grid of a bag's laser scans placed at its odometry poses (a :class:`visnav.datasets.bags.
    BagSource` with ``scan_topic`` and ``odom_topic``; the laser's mounting from the bag's tf, else the
    robot origin). Writes ``grid.png``, ``grid.npy``, ``comparison.png`` (the grid with the path),
    ``trajectory_odom.tum``, ``metrics.json`` and ``report.html``; returns the metrics.

    There is no published map to compare with: the figure shows how consistent the odometry keeps the
    scans (a drifting odometry smears walls)."""
    from visnav.eval.tum import write_tum

    folder = Path(folder)
    on_stage("reading the bag")
    t0 = time.perf_counter()
    scans = source.scans()
    path = source.odometry_trajectory()
    t_load = time.perf_counter() - t0
    on_stage("building the grid")
    t0 = time.perf_counter()
    grid = OccupancyGrid(
        resolution_m=resolution_m, max_range_m=max_range_m, clear_beyond_max_range=clear_beyond_max_range,
        traversal=traversal,
    ).integrate_scans(scans, path, every_n_scans=every_n_scans)
    t_grid = time.perf_counter() - t0
    if grid.n_beams_used_ == 0:
        raise ConfigError(
            f"--max-range ({max_range_m!r}): no reading of {source.scan_topic} under it inside the "
            "odometry's time span; nothing to map"
        )
    on_stage("writing the grid")
    files = grid.save(folder, "grid")
    write_tum(folder / "trajectory_odom.tum", path)
    inside = (scans.t_s >= path.t_s[0]) & (scans.t_s <= path.t_s[-1])
    metrics: dict[str, Any] = {
        "bag": str(source.path),
        "scan_topic": source.scan_topic,
        "odom_topic": source.odom_topic,
        "n_scans": int(len(scans)),
        "n_scans_in_odometry_span": int(inside.sum()),
        "beams_per_scan": int(scans.angles_rad.size),
        "scan_max_range_m": float(scans.max_range_m),
        "laser_mount": scans.T_robot_sensor.tolist(),
        "path_length_m": path.path_length_m(),
        "duration_s": path.duration_s,
        "grid": grid.stats(),
        "clear_beyond_max_range": clear_beyond_max_range,
        "traversal": traversal,
        "load_s": t_load,
        "grid_s": t_grid,
        "files": {k: str(v) for k, v in files.items()},
    }
    if log:
        log.path("/odometry/path", float(path.t_s[-1]), path.poses, frame_id="odom")
        log.grid("/grid", float(path.t_s[-1]), np.where(grid.known(), grid.probabilities(), np.nan),
                 grid.origin_xy_m, grid.resolution_m, frame_id="odom")
        idx = np.flatnonzero(inside)[::every_n_scans]
        poses = path.interpolate(scans.t_s[idx]).poses
        log.transform(float(scans.t_s[idx[0]]), "base_link", "laser", scans.T_robot_sensor)
        for k, pose in zip(idx, poses, strict=True):
            log.pose("/odometry/pose", float(scans.t_s[k]), pose, frame_id="odom")
            log.scan("/scan", float(scans.t_s[k]), scans.angles_rad, scans.ranges_m[k])
    _side_by_side(folder, grid, None, Path(source.path).name, path=path)
    report = Report(f"visnav grid: {Path(source.path).name}")
    report.add_section("Occupancy grid", (
        f"Log-odds occupancy grid (Thrun et al. 2005, Eq. 9.7; 10 cm cells by default, readings under "
        f"{max_range_m:g} m) from {int(inside.sum())} scans of {source.scan_topic} placed at the poses of "
        f"{source.odom_topic} (odometry only: no SLAM correction)."
    ))
    report.add_image("comparison.png", "The grid with the odometry path.")
    report.add_metrics({k: v for k, v in metrics["grid"].items() if k != "extent_m"}, caption="Grid")
    save_json(folder / "metrics.json", metrics)
    report.write(folder / "report.html")
    return metrics
