"""Building walls from a disparity image: lines ``d = alpha + beta * u`` in disparity space.

Paper 000-1 ("Stereo vision", "Filter Setup for the Walls of Buildings"): walls are extracted from
regions of consistent disparity, building regions are selected with the height information from
disparity and the a-priori one-floor height; a vertical planar wall is a line in the (u, d) plane,
``z = (alpha, beta)``. With :class:`~visnav.vision.stereo.StereoCamera` a vertical plane
``n_x X + n_z Z = c`` maps to ``d = f b n_z / c + (b n_x / c) (u - cx)``
(:meth:`StereoCamera.vertical_plane_line`).

Convention: ``u = column - cx`` [px], measured from the principal point, so ``alpha`` is the disparity
of the wall on the optical axis [px] and ``beta`` is dimensionless [px/px].

Steps (:meth:`WallExtractor.extract`)
1. candidate pixels: valid, ``d >= min_disparity_px``; with ``camera_height_m`` only pixels at least
   ``min_height_m`` above the ground (``height = h_cam - (v - cy) b / d``, camera y axis down);
2. regions: connected components after cutting pixels at disparity jumps ``> jump_px``; small
   regions dropped; with ``floor_height_m`` (the one-floor prior) a region must span at least that
   height in metres;
3. per region, one robust disparity per column (median over its rows), and the height above the ground
   of the region's lowest pixel in that column;
4. sequential RANSAC over columns (2-column line hypotheses, inlier band ``inlier_px``), the longest
   contiguous run of inlier columns kept, then a least-squares refit with covariance
   ``cov = s^2 (A^T A)^{-1} k`` where ``s^2`` is the residual variance (at least ``sigma_floor_px^2``)
   and ``k = max(column_correlation_px / column_step, (1 + rho) / (1 - rho))`` accounts for
   neighbouring columns sharing matching windows (``rho``: lag-1 autocorrelation of the residuals),
   plus ``disparity_bias_px^2`` on ``alpha`` (an error common to the wall); columns are finally
   given to the nearest of the region's lines (so a building corner splits cleanly);
5. with ``max_bottom_height_m`` (and ``camera_height_m``), a wall whose columns' lowest pixels lie, in
   the median, higher above the ground than that is dropped: a building stands on the ground, while a
   tree crown or an awning, whose regions are just as planar in disparity, floats above it (our
   addition, not the paper's; parked cars hide a wall's foot in some columns only, so the median).

Measured on the campus renderer (``visnav.sim.campus``, 640x480, b = 0.5 m, 17 frames of the
route, BM block 11): 44 walls, mean NEES of ``(alpha, beta)`` against the true walls 2.43 (2 ideal),
93 % inside the 95 % chi-square(2) bound; 52 ms per frame on top of BM's 47 ms.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray
from scipy import ndimage

from visnav.errors import ConfigError, check_non_negative, check_positive
from visnav.vision.stereo import CameraTilt, DisparityMap, StereoCamera

__all__ = ["WallExtractor", "WallObservation", "fit_disparity_line"]

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class WallObservation:
    """One vertical wall seen in a disparity image: ``d = alpha + beta * u`` with ``u = col - cx``.

    Attributes
    ----------
    alpha : float
        Disparity at ``u = 0`` (the principal point column) [px].
    beta : float
        Disparity slope along the row [px/px].
    cov : ndarray of shape (2, 2)
        Covariance of ``(alpha, beta)``.
    u_min, u_max : float
        Column span of the wall, principal-point relative [px].
    n_inliers : int
        Number of columns supporting the line.
    rmse_px : float
        RMS residual of the column disparities about the line [px].
    region : int
        Label of the disparity region it came from (see :meth:`WallExtractor.regions`).
    v_top, v_bottom : int
        Highest and lowest image row of the region's pixels within the wall's columns.
    """

    alpha: float
    beta: float
    cov: FloatArray
    u_min: float
    u_max: float
    n_inliers: int
    rmse_px: float = 0.0
    region: int = 0
    v_top: int = 0
    v_bottom: int = 0

    @property
    def z(self) -> FloatArray:
        """The observation vector ``(alpha, beta)``."""
        return np.array([self.alpha, self.beta])

    def disparity_at(self, u_px: NDArray) -> FloatArray:
        """Predicted disparity at principal-point-relative columns ``u`` [px]."""
        return self.alpha + self.beta * np.asarray(u_px, dtype=float)


@dataclass(frozen=True)
class LineFit:
    """Least-squares line ``d = alpha + beta u`` with covariance (see :func:`fit_disparity_line`)."""

    alpha: float
    beta: float
    cov: FloatArray
    rmse_px: float
    residuals: FloatArray = field(repr=False)


def fit_disparity_line(
    u_px: NDArray, d_px: NDArray, *, sigma_floor_px: float = 0.05, inflation: float = 1.0
) -> LineFit:
    """Ordinary least squares of ``d = alpha + beta u`` and its covariance ``s^2 (A^T A)^{-1} k``.

    ``s^2 = max(sum r^2 / (n - 2), sigma_floor_px^2)``, ``k = inflation``. Needs >= 3 distinct ``u``.
    """
    u = np.asarray(u_px, dtype=float)
    d = np.asarray(d_px, dtype=float)
    if u.shape != d.shape or u.ndim != 1 or u.size < 3 or np.ptp(u) == 0:
        raise ConfigError(f"fit_disparity_line needs >= 3 points with distinct u (got {u.size})")
    a = np.column_stack([np.ones_like(u), u])
    ata = a.T @ a
    coef = np.linalg.solve(ata, a.T @ d)
    r = d - a @ coef
    s2 = max(float(r @ r) / (u.size - 2), sigma_floor_px**2)
    cov = s2 * inflation * np.linalg.inv(ata)
    return LineFit(float(coef[0]), float(coef[1]), 0.5 * (cov + cov.T), float(np.sqrt(np.mean(r * r))), r)


class WallExtractor:
    """Extract vertical walls (lines in disparity space) from a left-view disparity map.

    Parameters
    ----------
    camera : StereoCamera
        Intrinsics; ``cx`` defines ``u``, ``f``, ``b``, ``cy`` the height test.
    min_disparity_px : float, default=1.0
        Ignore farther pixels (sky, horizon).
    jump_px : float, default=1.0
        A disparity difference between 4-neighbours above this separates regions.
    min_region_px : int, default=300
        Smallest region (pixels) considered.
    camera_height_m : float or None, default=None
        Height of the camera above the ground; enables the ground cut.
    min_height_m : float, default=0.3
        With ``camera_height_m``: keep pixels at least this high above the ground.
    floor_height_m : float or None, default=None
        One-floor prior: a building region must span at least this height [m] (needs ``camera_height_m``
        only for the ground cut, not for the span).
    min_rows_per_column : int, default=5
        Columns with fewer region pixels give no disparity sample.
    column_step : int, default=1
        Use every n-th column.
    min_columns : int, default=20
        Fewest inlier columns for a wall.
    inlier_px : float, default=0.5
        RANSAC inlier band on column disparities [px].
    max_gap_px : int, default=8
        Inlier columns farther apart than this split a wall (the longest run is kept).
    ransac_iters : int, default=200
    max_walls : int, default=8
    sigma_floor_px : float, default=0.05
        Floor of the residual standard deviation in the covariance [px].
    column_correlation_px : float, default=9.0
        Columns this close share SAD windows (the matcher's block size); inflates the covariance.
    disparity_bias_px : float, default=0.1
        Standard deviation of an error common to the whole wall (sub-pixel locking of block matching,
        rectification); added to the variance of ``alpha``.
    max_bottom_height_m : float or None, default=None
        Step 5: drop walls whose median column foot is higher above the ground [m] (needs
        ``camera_height_m``; None: no test).
    hidden_foot_rows : int, default=0
        With ``max_bottom_height_m``: a column whose lowest region pixel rests on something nearer (a
        disparity larger than the column's by more than ``jump_px`` within this many rows below, e.g. a
        parked car in front of a facade) counts as standing on the ground, its foot being hidden; a
        floating region (a tree crown) has only farther things or sky below it. 0: no exemption.
    pitch_rad, roll_rad : float, default=0
        Tilt of the head (:class:`~visnav.vision.stereo.CameraTilt`): the height cut is made in the level
        frame and each column sample is brought to the level camera before the line fit (``extract``'s
        ``tilt`` argument overrides it per frame).
    """

    def __init__(
        self,
        camera: StereoCamera,
        *,
        min_disparity_px: float = 1.0,
        jump_px: float = 1.0,
        min_region_px: int = 300,
        camera_height_m: float | None = None,
        min_height_m: float = 0.3,
        floor_height_m: float | None = None,
        min_rows_per_column: int = 5,
        column_step: int = 1,
        min_columns: int = 20,
        inlier_px: float = 0.5,
        max_gap_px: int = 8,
        ransac_iters: int = 200,
        max_walls: int = 8,
        sigma_floor_px: float = 0.05,
        column_correlation_px: float = 9.0,
        disparity_bias_px: float = 0.1,
        max_bottom_height_m: float | None = None,
        hidden_foot_rows: int = 0,
        pitch_rad: float = 0.0,
        roll_rad: float = 0.0,
    ) -> None:
        self.camera = camera
        self.min_disparity_px = min_disparity_px
        self.jump_px = jump_px
        self.min_region_px = min_region_px
        self.camera_height_m = camera_height_m
        self.min_height_m = min_height_m
        self.floor_height_m = floor_height_m
        self.min_rows_per_column = min_rows_per_column
        self.column_step = column_step
        self.min_columns = min_columns
        self.inlier_px = inlier_px
        self.max_gap_px = max_gap_px
        self.ransac_iters = ransac_iters
        self.max_walls = max_walls
        self.sigma_floor_px = sigma_floor_px
        self.column_correlation_px = column_correlation_px
        self.disparity_bias_px = disparity_bias_px
        self.max_bottom_height_m = max_bottom_height_m
        self.hidden_foot_rows = hidden_foot_rows
        self.pitch_rad = pitch_rad
        self.roll_rad = roll_rad
        self._check()

    def _check(self) -> None:
        if not isinstance(self.camera, StereoCamera):
            raise ConfigError(f"camera must be a StereoCamera, got {type(self.camera).__name__}")
        check_non_negative("min_disparity_px", self.min_disparity_px)
        check_positive("jump_px", self.jump_px)
        check_positive("inlier_px", self.inlier_px)
        check_positive("sigma_floor_px", self.sigma_floor_px)
        check_positive("column_correlation_px", self.column_correlation_px)
        check_non_negative("disparity_bias_px", self.disparity_bias_px)
        if self.camera_height_m is not None:
            check_positive("camera_height_m", self.camera_height_m)
        if self.floor_height_m is not None:
            check_positive("floor_height_m", self.floor_height_m)
        if self.max_bottom_height_m is not None:
            check_positive("max_bottom_height_m", self.max_bottom_height_m)
            if self.camera_height_m is None:
                raise ConfigError("max_bottom_height_m needs camera_height_m (the height of the ground)")
        for name in ("min_region_px", "min_rows_per_column", "column_step", "ransac_iters", "max_walls"):
            if int(getattr(self, name)) < 1:
                raise ConfigError(f"{name} ({getattr(self, name)}) must be >= 1")
        if self.min_columns < 3:
            raise ConfigError(f"min_columns ({self.min_columns}) must be >= 3")
        if int(self.hidden_foot_rows) < 0:
            raise ConfigError(f"hidden_foot_rows ({self.hidden_foot_rows}) must be >= 0")
        if self.max_gap_px < 1:
            raise ConfigError(f"max_gap_px ({self.max_gap_px}) must be >= 1")

    # -- step 1-2: regions ------------------------------------------------------------------------
    def candidates(self, disparity: DisparityMap, tilt: CameraTilt | None = None) -> NDArray[np.bool_]:
        """Pixels that may belong to a building: valid, near enough, above the ground (if known; the
        height is taken in the level frame of ``tilt``)."""
        d = disparity.disparity
        mask = disparity.valid & (d >= max(self.min_disparity_px, 1e-6))
        if self.camera_height_m is not None:
            tilt = self._tilt(tilt)
            rows = np.arange(d.shape[0], dtype=np.float64)[:, None]
            cols = np.arange(d.shape[1], dtype=np.float64)[None, :]
            up = tilt.height_above_camera_m(self.camera, cols, rows, np.where(mask, d, 1.0))
            mask &= (self.camera_height_m + up) >= self.min_height_m
        return mask

    def _tilt(self, tilt: CameraTilt | None) -> CameraTilt:
        return tilt if tilt is not None else CameraTilt(self.pitch_rad, self.roll_rad)

    def regions(
        self, disparity: DisparityMap, tilt: CameraTilt | None = None
    ) -> tuple[NDArray[np.int32], int]:
        """Label image of building regions (0 = none) and the number of labels."""
        d = disparity.disparity.astype(np.float64)
        mask = self.candidates(disparity, tilt)
        cut = np.zeros_like(mask)
        jump_u = (np.abs(np.diff(d, axis=1)) > self.jump_px) & mask[:, 1:] & mask[:, :-1]
        jump_v = (np.abs(np.diff(d, axis=0)) > self.jump_px) & mask[1:, :] & mask[:-1, :]
        cut[:, 1:] |= jump_u
        cut[:, :-1] |= jump_u
        cut[1:, :] |= jump_v
        cut[:-1, :] |= jump_v
        labels, n = ndimage.label(mask & ~cut)
        if n == 0:
            return labels.astype(np.int32), 0
        sizes = np.bincount(labels.ravel(), minlength=n + 1)
        keep = sizes >= self.min_region_px
        keep[0] = False
        if self.floor_height_m is not None and keep.any():
            keep &= self._tall_enough(labels, sizes, d)
        remap = np.zeros(n + 1, dtype=np.int32)
        remap[keep] = np.arange(1, int(keep.sum()) + 1, dtype=np.int32)
        return remap[labels], int(keep.sum())

    def _tall_enough(self, labels: NDArray, sizes: NDArray, d: FloatArray) -> NDArray[np.bool_]:
        """Regions whose metric height (row extent x depth / f at their mean disparity) >= one floor."""
        mean_d = np.bincount(labels.ravel(), weights=d.ravel(), minlength=sizes.size) / np.maximum(sizes, 1)
        rows = np.zeros(sizes.size)
        for k, sl in enumerate(ndimage.find_objects(labels), start=1):
            if sl is not None:
                rows[k] = sl[0].stop - sl[0].start
        height_m = rows * self.camera.baseline_m / np.maximum(mean_d, 1e-6)
        return height_m >= self.floor_height_m  # type: ignore[operator]

    # -- step 3-4: walls --------------------------------------------------------------------------
    def extract(
        self, disparity: DisparityMap, rng: np.random.Generator | None = None, tilt: CameraTilt | None = None
    ) -> list[WallObservation]:
        """Walls of all building regions, sorted by column span (left to right).

        ``rng`` drives the RANSAC hypotheses (default: ``np.random.default_rng(0)``, deterministic).
        With a ``tilt`` (or the constructor's pitch/roll), each column's median sample ``(u, v_mid, d)``
        is moved to the level camera (:meth:`CameraTilt.to_level`) before the fit, so ``(alpha, beta)``
        are the level camera's, as the map's wall model predicts them.
        """
        if not isinstance(disparity, DisparityMap):
            raise ConfigError(f"extract needs a DisparityMap, got {type(disparity).__name__}")
        rng = np.random.default_rng(0) if rng is None else rng
        tilt = self._tilt(tilt)
        labels, n = self.regions(disparity, tilt)
        walls: list[WallObservation] = []
        for region, sl in enumerate(ndimage.find_objects(labels), start=1):
            if sl is None:
                continue
            cols, dcol, top, bottom = self._column_samples(
                disparity.disparity[sl], labels[sl] == region, sl[0].start, sl[1].start
            )
            foot = self._foot_height(cols, bottom, dcol, tilt)
            if self.hidden_foot_rows > 0 and self.max_bottom_height_m is not None and cols.size:
                foot[self._foot_hidden(disparity, cols, bottom, dcol)] = 0.0
            if not tilt.is_level and cols.size:
                u_l, _, d_l = tilt.to_level(self.camera, cols, 0.5 * (top + bottom), dcol)
                order = np.argsort(u_l)
                cols, dcol = np.rint(u_l[order]).astype(np.int64), d_l[order]
                top, bottom, foot = top[order], bottom[order], foot[order]
                cols, first = np.unique(cols, return_index=True)
                dcol, top, bottom, foot = dcol[first], top[first], bottom[first], foot[first]
            walls.extend(self._ransac_walls(region, cols, dcol, top, bottom, rng, foot))
            if len(walls) >= self.max_walls:
                break
        walls.sort(key=lambda w: w.u_min)
        return walls[: self.max_walls]

    def _foot_height(
        self, cols: NDArray[np.int64], bottom: NDArray[np.int64], dcol: FloatArray, tilt: CameraTilt
    ) -> FloatArray:
        """Height above the ground [m] of each column's lowest region pixel (zeros without the test)."""
        if self.max_bottom_height_m is None or self.camera_height_m is None:
            return np.zeros(cols.size)
        return self.camera_height_m + tilt.height_above_camera_m(self.camera, cols, bottom, dcol)

    def _foot_hidden(
        self, disparity: DisparityMap, cols: NDArray[np.int64], bottom: NDArray[np.int64], dcol: FloatArray
    ) -> NDArray[np.bool_]:
        """Columns whose lowest region pixel rests on something nearer: within ``hidden_foot_rows``
        rows below it, a valid disparity above the column's by more than ``jump_px``."""
        d, valid = disparity.disparity, disparity.valid
        rows = bottom[None, :] + np.arange(1, self.hidden_foot_rows + 1)[:, None]  # (k, n)
        inside = rows < d.shape[0]
        rows = np.minimum(rows, d.shape[0] - 1)
        below = np.where(valid[rows, cols[None, :]] & inside, d[rows, cols[None, :]], -np.inf)
        return np.any(below > dcol[None, :] + self.jump_px, axis=0)

    def _column_samples(
        self, d: NDArray[np.float32], inside: NDArray[np.bool_], row0: int, col0: int
    ) -> tuple[NDArray[np.int64], FloatArray, NDArray[np.int64], NDArray[np.int64]]:
        """Median region disparity per column (columns with enough pixels), plus top/bottom rows.

        ``d`` and ``inside`` are the region's bounding box, whose corner is ``(row0, col0)``.
        """
        start = (-col0) % self.column_step  # keep global columns on the column_step grid
        inside = inside[:, start :: self.column_step]
        counts = inside.sum(axis=0)
        ok = counts >= self.min_rows_per_column
        if not ok.any():
            empty = np.zeros(0, dtype=np.int64)
            return empty, np.zeros(0), empty, empty
        inside = inside[:, ok]
        vals = np.where(inside, d[:, start :: self.column_step][:, ok].astype(np.float64), np.inf)
        vals.sort(axis=0)  # the region's values first, +inf (outside) last
        c = counts[ok]
        j = np.arange(c.size)
        med = 0.5 * (vals[(c - 1) // 2, j] + vals[c // 2, j])
        rows = np.arange(inside.shape[0])[:, None]
        top = np.where(inside, rows, inside.shape[0]).min(axis=0) + row0
        bottom = np.where(inside, rows, -1).max(axis=0) + row0
        cols = col0 + start + np.flatnonzero(ok) * self.column_step
        return cols.astype(np.int64), med, top.astype(np.int64), bottom.astype(np.int64)

    def _ransac_walls(
        self,
        region: int,
        cols: NDArray[np.int64],
        dcol: FloatArray,
        top: NDArray[np.int64],
        bottom: NDArray[np.int64],
        rng: np.random.Generator,
        foot: FloatArray,
    ) -> list[WallObservation]:
        u_all = cols.astype(np.float64) - self.camera.cx_px
        remaining = np.ones(cols.size, dtype=bool)
        lines: list[tuple[float, float]] = []
        while remaining.sum() >= self.min_columns and len(lines) < self.max_walls:
            idx = np.flatnonzero(remaining)
            run = self._best_run(u_all[idx], dcol[idx], rng)
            if run is None:
                break
            sel = idx[run]
            beta, alpha = np.polyfit(u_all[sel], dcol[sel], 1)
            lines.append((float(alpha), float(beta)))
            remaining[sel] = False
        return [
            w
            for k in range(len(lines))
            if (w := self._refit(k, lines, region, u_all, dcol, top, bottom, foot)) is not None
        ]

    def _refit(
        self,
        k: int,
        lines: list[tuple[float, float]],
        region: int,
        u: FloatArray,
        d: FloatArray,
        top: NDArray[np.int64],
        bottom: NDArray[np.int64],
        foot: FloatArray,
    ) -> WallObservation | None:
        """Final fit of line ``k`` on the columns closer to it than to the region's other lines; None
        when too few columns remain or (step 5) its foot floats above the ground."""
        ab = np.asarray(lines)
        res = np.abs(d[None, :] - (ab[:, :1] + ab[:, 1:] * u[None, :]))
        mine = (np.argmin(res, axis=0) == k) & (res[k] <= self.inlier_px)
        sel = _longest_run(np.flatnonzero(mine), u, self.max_gap_px)
        if sel.size < self.min_columns or np.ptp(u[sel]) == 0:
            return None
        if self.max_bottom_height_m is not None and np.median(foot[sel]) > self.max_bottom_height_m:
            return None
        fit = fit_disparity_line(u[sel], d[sel], sigma_floor_px=self.sigma_floor_px)
        cov = fit.cov * self._inflation(fit.residuals)
        cov = cov + np.diag([self.disparity_bias_px**2, 0.0])
        return WallObservation(
            alpha=fit.alpha,
            beta=fit.beta,
            cov=cov,
            u_min=float(u[sel].min()),
            u_max=float(u[sel].max()),
            n_inliers=int(sel.size),
            rmse_px=fit.rmse_px,
            region=region,
            v_top=int(top[sel].min()),
            v_bottom=int(bottom[sel].max()),
        )

    def _inflation(self, residuals: FloatArray) -> float:
        """Covariance factor for correlated column samples: neighbouring columns share SAD windows
        (at least ``column_correlation_px / column_step``) and the residuals' lag-1 autocorrelation
        ``rho`` gives ``(1 + rho) / (1 - rho)`` (effective sample size of an AR(1) sequence)."""
        return max(1.0, self.column_correlation_px / self.column_step, _ar1_factor(residuals))

    def _best_run(self, u: FloatArray, d: FloatArray, rng: np.random.Generator) -> NDArray[np.int64] | None:
        """Indices of the longest contiguous inlier run of the best RANSAC line (None if too short)."""
        n = u.size
        pairs = rng.integers(0, n, size=(self.ransac_iters, 2))
        du = u[pairs[:, 1]] - u[pairs[:, 0]]
        good = np.abs(du) >= 2.0
        if not good.any():
            return None
        pairs, du = pairs[good], du[good]
        beta = (d[pairs[:, 1]] - d[pairs[:, 0]]) / du
        alpha = d[pairs[:, 0]] - beta * u[pairs[:, 0]]
        inl = np.abs(d[None, :] - (alpha[:, None] + beta[:, None] * u[None, :])) <= self.inlier_px
        best = int(np.argmax(inl.sum(axis=1)))
        mask = inl[best]
        for _ in range(2):  # refit on inliers, re-select (least squares polish of the hypothesis)
            if mask.sum() < 3 or np.ptp(u[mask]) == 0:
                break
            b, a = np.polyfit(u[mask], d[mask], 1)
            mask = np.abs(d - (a + b * u)) <= self.inlier_px
        run = _longest_run(np.flatnonzero(mask), u, self.max_gap_px)
        return run if run.size >= self.min_columns else None


def _ar1_factor(residuals: FloatArray) -> float:
    """Variance factor ``(1 + rho) / (1 - rho)`` of a mean of AR(1) samples with lag-1 correlation rho."""
    r = residuals - residuals.mean()
    den = float(r @ r)
    if r.size < 4 or den <= 0:
        return 1.0
    rho = float(np.clip((r[1:] @ r[:-1]) / den, 0.0, 0.95))
    return (1.0 + rho) / (1.0 - rho)


def _longest_run(inliers: NDArray[np.int64], u: FloatArray, max_gap: float) -> NDArray[np.int64]:
    """The longest subsequence of ``inliers`` whose consecutive ``u`` differ by at most ``max_gap``."""
    if inliers.size == 0:
        return inliers
    breaks = np.flatnonzero(np.diff(u[inliers]) > max_gap)
    starts = np.concatenate([[0], breaks + 1])
    ends = np.concatenate([breaks + 1, [inliers.size]])
    k = int(np.argmax(ends - starts))
    return inliers[starts[k] : ends[k]]
