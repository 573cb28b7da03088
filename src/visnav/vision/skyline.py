"""Sky segmentation and skylines; building corners and vanishing points from them (paper 000-1).

Paper 000-1, "Vanishing Points" and "Corners of Buildings": the skyline is the lower boundary of the
sky region at the top of the image. A *vertical* skyline (the silhouette edge of a building against
the sky) is a building corner, observed as ``z = (u, d)``: its column and the building's disparity
there. A *non-vertical* skyline is a roof edge, a horizontal 3-D line; with a level camera (no pitch or
roll) its image passes through the vanishing point of the wall direction on the horizon row
``v = cy``. The angle between the image plane and the ray to that vanishing point,
``theta_vp = atan2(f, u_vp - cx)`` (defined modulo pi), gives the robot heading
``theta = pi/2 + theta_b - theta_vp`` for a wall of direction ``theta_b``
(:class:`visnav.localization.models.VanishingPointModel`).

Steps of :meth:`SkylineDetector.detect`:

1. sky candidates: bright (``>= min_sky_intensity``), untextured (local standard deviation in a
   ``texture_window`` box ``<= max_sky_std``) and, when a disparity map is given, without a disparity
   of at least ``min_object_disparity_px``; the sky is the part of them connected to the top row, taken
   column-wise from the top (``skyline_v[u]`` = number of sky rows, i.e. the first non-sky row);
2. vertical skylines: jumps ``|skyline_v[u+1] - skyline_v[u]| >= jump_px``; the building is on the side
   with the higher skyline, its disparity the median of valid disparities just inside and below it;
3. non-vertical skylines: between jumps, the profile is split recursively at its largest deviation
   from a straight line (Douglas-Peucker, tolerance ``line_tol_px``); straight pieces at least
   ``min_segment_px`` long are least-squares lines ``v = a + m (u - cx)`` whose covariance gives the
   standard deviation of ``theta_vp``.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import cv2
import numpy as np
from numpy.typing import NDArray

from visnav.errors import ConfigError, check_positive
from visnav.vision.stereo import CameraTilt, DisparityMap, StereoCamera, as_gray_u8

FloatArray = NDArray[np.float64]

__all__ = [
    "CornerObservation",
    "SkylineDetector",
    "SkylineResult",
    "SkylineSegment",
    "VanishingPointObservation",
]


@dataclass(frozen=True)
class CornerObservation:
    """A vertical skyline: a building corner at column ``u_px`` (raw column) with disparity ``d_px``.

    ``cov`` is the (2, 2) covariance of ``(u_px, d_px)``; ``v_top`` the row where the corner meets the
    roof; ``side`` is ``-1`` when the building is left of the edge, ``+1`` when right.
    """

    u_px: float
    d_px: float
    cov: FloatArray
    v_top: float
    side: int

    @property
    def z(self) -> FloatArray:
        return np.array([self.u_px, self.d_px])


@dataclass(frozen=True)
class SkylineSegment:
    """A straight non-vertical skyline ``v = a + m (u - cx)`` over columns ``[u0, u1]``."""

    u0: int
    u1: int
    a_px: float
    slope: float
    cov: FloatArray
    rmse_px: float


@dataclass(frozen=True)
class VanishingPointObservation:
    """Angle ``theta_vp`` in ``[0, pi)`` between the image plane and the ray to a vanishing point.

    ``u_vp_px`` is the vanishing point's raw column on the horizon (``inf`` for a line parallel to the
    image plane); ``segment`` is the skyline it came from; ``disparity_px`` the median disparity just
    below that skyline (the top of the facade whose roof line it is; NaN where too few pixels there have
    a valid disparity, None when no disparity map was given), which tells which wall the roof line
    belongs to.
    """

    theta_vp_rad: float
    sigma_rad: float
    u_vp_px: float
    segment: SkylineSegment
    disparity_px: float | None = None


@dataclass(frozen=True)
class SkylineResult:
    """Sky mask ``(H, W)``, skyline row per column (``-1`` where the column has no sky at the top or only
    sky), and the features found."""

    sky: NDArray[np.bool_] = field(repr=False)
    skyline_v: FloatArray = field(repr=False)
    corners: list[CornerObservation]
    segments: list[SkylineSegment]
    vanishing_points: list[VanishingPointObservation]


class SkylineDetector:
    """Skylines of a level camera's image.

    Parameters
    ----------
    camera : StereoCamera
        ``f``, ``cx``, ``cy`` (the horizon row is ``cy``).
    min_sky_intensity : int, default=170
    max_sky_std : float, default=4.0
        Largest local standard deviation of a sky pixel [grey levels].
    texture_window : int, default=5
    min_object_disparity_px : float, default=1.0
        With a disparity map: pixels with at least this disparity are never sky.
    jump_px : float, default=8.0
        Skyline step between neighbouring columns that makes a vertical skyline [rows].
    line_tol_px : float, default=1.5
    min_segment_px : int, default=30
        Shortest straight skyline used for a vanishing point [columns].
    disparity_erode_px : int, default=13
        Erosion of the "has disparity" mask before it vetoes sky (about the matcher's block size: block
        matching spreads a foreground disparity half a window into the sky; intensity and texture
        decide the boundary itself).
    horizon_band_px : float, default=3.0
        Skylines within this many rows of the horizon ``cy`` everywhere are the ground's, not a roof's.
    max_sigma_theta_rad : float, default=0.05
        Vanishing points less certain than this (~3 degrees) are not reported.
    border_px : int, default=4
        Ignore skyline features this close to the left/right image border.
    corner_window_px : tuple of int, default=(3, 12)
        Columns inside the building (from the edge) whose disparities give the corner's ``d``.
    sigma_u_px : float, default=1.0
        Std of the corner column.
    sigma_d_floor_px : float, default=0.3
    sigma_theta_floor_rad : float, default=0.007
        Floor of the vanishing-point angle's std (~0.4 degrees).
    facade_rows_px : tuple of int, default=(3, 15)
        Rows below the skyline (from, to) whose disparities give a vanishing point's ``disparity_px``
        (from 3: the matcher spreads disparity across the roof line by a few rows).
    pitch_rad, roll_rad : float, default=0
        Tilt of the camera (:class:`~visnav.vision.stereo.CameraTilt`): the horizon is the image of the
        level plane, a vanishing point is where a roof skyline meets it and its angle is taken in the
        level frame, and corners are reported as the level camera sees them (``detect``'s ``tilt``
        argument overrides it per frame).
    """

    def __init__(
        self,
        camera: StereoCamera,
        *,
        min_sky_intensity: int = 170,
        max_sky_std: float = 4.0,
        texture_window: int = 5,
        min_object_disparity_px: float = 1.0,
        jump_px: float = 8.0,
        line_tol_px: float = 1.5,
        min_segment_px: int = 30,
        disparity_erode_px: int = 13,
        horizon_band_px: float = 3.0,
        max_sigma_theta_rad: float = 0.05,
        border_px: int = 4,
        corner_window_px: tuple[int, int] = (3, 12),
        sigma_u_px: float = 1.0,
        sigma_d_floor_px: float = 0.3,
        sigma_theta_floor_rad: float = 0.007,
        facade_rows_px: tuple[int, int] = (3, 15),
        pitch_rad: float = 0.0,
        roll_rad: float = 0.0,
    ) -> None:
        self.camera = camera
        self.pitch_rad = pitch_rad
        self.roll_rad = roll_rad
        self.min_sky_intensity = min_sky_intensity
        self.max_sky_std = max_sky_std
        self.texture_window = texture_window
        self.min_object_disparity_px = min_object_disparity_px
        self.jump_px = jump_px
        self.line_tol_px = line_tol_px
        self.min_segment_px = min_segment_px
        self.disparity_erode_px = disparity_erode_px
        self.horizon_band_px = horizon_band_px
        self.max_sigma_theta_rad = max_sigma_theta_rad
        self.border_px = border_px
        self.corner_window_px = corner_window_px
        self.sigma_u_px = sigma_u_px
        self.sigma_d_floor_px = sigma_d_floor_px
        self.sigma_theta_floor_rad = sigma_theta_floor_rad
        rows_from_to = tuple(int(v) for v in facade_rows_px)
        if len(rows_from_to) != 2 or not 0 <= rows_from_to[0] < rows_from_to[1]:
            raise ConfigError(f"facade_rows_px ({facade_rows_px!r}) must be (from, to) with 0 <= from < to")
        self.facade_rows_px = rows_from_to
        if not isinstance(camera, StereoCamera):
            raise ConfigError(f"camera must be a StereoCamera, got {type(camera).__name__}")
        for name in (
            "max_sky_std",
            "jump_px",
            "line_tol_px",
            "sigma_u_px",
            "sigma_d_floor_px",
            "sigma_theta_floor_rad",
        ):
            check_positive(name, getattr(self, name))
        if self.texture_window < 3 or self.texture_window % 2 == 0:
            raise ConfigError(f"texture_window ({self.texture_window}) must be odd and >= 3")
        if self.min_segment_px < 3:
            raise ConfigError(f"min_segment_px ({self.min_segment_px}) must be >= 3")

    # ------------------------------------------------------------------ step 1
    def sky_mask(self, image: NDArray, disparity: DisparityMap | None = None) -> NDArray[np.bool_]:
        """Boolean sky mask ``(H, W)``: candidates connected to the top row, column-wise from the top."""
        g = as_gray_u8(image).astype(np.float32)
        k = (self.texture_window, self.texture_window)
        mean = cv2.blur(g, k)
        var = np.maximum(cv2.blur(g * g, k) - mean * mean, 0.0)
        cand = (g >= self.min_sky_intensity) & (var <= self.max_sky_std**2)
        if disparity is not None:
            if disparity.shape != g.shape:
                raise ConfigError(f"disparity map {disparity.shape} and image {g.shape} differ in size")
            obj = (disparity.valid & (disparity.disparity >= self.min_object_disparity_px)).astype(np.uint8)
            e = self.disparity_erode_px
            if e > 1:  # block matching spreads a foreground disparity over about a window: undo that
                obj = np.asarray(cv2.erode(obj, np.ones((e, e), np.uint8)), dtype=np.uint8)
            cand &= ~obj.astype(bool)
        return np.cumprod(cand, axis=0).astype(bool)

    # ------------------------------------------------------------------ steps 2-3
    def detect(
        self, image: NDArray, disparity: DisparityMap | None = None, tilt: CameraTilt | None = None
    ) -> SkylineResult:
        """Sky, skyline profile, vertical skylines (corners, need ``disparity``) and vanishing points."""
        tilt = tilt if tilt is not None else CameraTilt(self.pitch_rad, self.roll_rad)
        sky = self.sky_mask(image, disparity)
        H, W = sky.shape
        rows = sky.sum(axis=0).astype(np.float64)
        ok = (rows > 0) & (rows < H)
        skyline = np.where(ok, rows, -1.0)
        b = self.border_px
        jumps = np.flatnonzero(ok[:-1] & ok[1:] & (np.abs(np.diff(rows)) >= self.jump_px))
        jumps = jumps[(jumps >= b) & (jumps < W - 1 - b)]
        horizon = tilt.horizon_rows(self.camera, np.arange(W))
        corners = [] if disparity is None else [
            c for j in jumps if (c := self._corner(j, rows, disparity, horizon, tilt))
        ]
        segments = self._segments(rows, ok, jumps)
        segments = [
            s for s in segments
            if np.abs(rows[s.u0 : s.u1 + 1] - horizon[s.u0 : s.u1 + 1]).max() > self.horizon_band_px
        ]
        vps = [
            v for s in segments if (v := self._vanishing_point(s, tilt)).sigma_rad <= self.max_sigma_theta_rad
        ]
        if disparity is not None:
            vps = [replace(v, disparity_px=self._facade_disparity(v.segment, rows, disparity)) for v in vps]
        return SkylineResult(sky, skyline, corners, segments, vps)

    def _facade_disparity(self, seg: SkylineSegment, rows: FloatArray, disp: DisparityMap) -> float:
        """Median valid disparity in the rows ``facade_rows_px`` below the skyline over the segment's
        columns (NaN with fewer than 10 valid pixels)."""
        cols = np.arange(seg.u0, seg.u1 + 1)
        lo, hi = self.facade_rows_px
        r = rows[cols].astype(np.int64)[:, None] + np.arange(lo, hi)[None, :]
        inside = r < disp.shape[0]
        r = np.minimum(r, disp.shape[0] - 1)
        c = np.broadcast_to(cols[:, None], r.shape)
        vals = disp.disparity[r, c]
        ok = inside & disp.valid[r, c] & (vals >= self.min_object_disparity_px)
        return float(np.median(vals[ok])) if ok.sum() >= 10 else float("nan")

    def _corner(
        self, j: int, rows: FloatArray, disp: DisparityMap, horizon: FloatArray, tilt: CameraTilt
    ) -> CornerObservation | None:
        """Corner at the edge between columns ``j`` and ``j + 1`` (as the level camera sees it)."""
        side = -1 if rows[j] < rows[j + 1] else 1  # building on the side with the higher skyline
        top = float(min(rows[j], rows[j + 1]))
        lo, hi = self.corner_window_px
        cols = np.arange(j - hi + 1, j - lo + 2) if side < 0 else np.arange(j + lo, j + hi + 1)
        cols = cols[(cols >= 0) & (cols < disp.shape[1])]
        r0 = int(top) + 3
        r1 = min(int(top) + 60, int(horizon[j]) + 60, disp.shape[0])
        if cols.size == 0 or r1 <= r0:
            return None
        block_d = disp.disparity[r0:r1, cols]
        ok = disp.valid[r0:r1, cols] & (block_d >= self.min_object_disparity_px)
        vals = block_d[ok]
        if vals.size < 10:
            return None
        # the texture window widens the non-sky side by half a window: move the edge back
        u = j + 0.5 + side * (self.texture_window // 2)
        d, sigma_d = self._edge_disparity(block_d, ok, cols, u)
        if not np.isfinite(d):
            return None
        if not tilt.is_level:  # the edge's column where it crosses the horizon, seen level
            u_h = u + (horizon[j] - top) * np.tan(tilt.roll_rad)
            ul, _, dl = tilt.to_level(self.camera, u_h, horizon[j], d)
            u, d = float(ul), float(dl)
        return CornerObservation(u, d, np.diag([self.sigma_u_px**2, sigma_d**2]), top, side)

    def _edge_disparity(
        self, block_d: NDArray, ok: NDArray[np.bool_], cols: NDArray[np.int64], u_edge: float
    ) -> tuple[float, float]:
        """Disparity of the corner itself: the wall beside a convex corner recedes from it, so the
        window's median is biased to the far side. A robust line through the per-column medians is
        extrapolated to the edge column ``u_edge``; its std is the fit's (floored), or the spread of the
        values when there are too few columns for a line."""
        med, cu = [], []
        for k in range(cols.size):
            v = block_d[ok[:, k], k]
            if v.size >= 3:
                med.append(float(np.median(v)))
                cu.append(float(cols[k]))
        if len(med) < 4:
            vals = block_d[ok]
            d = float(np.median(vals))
            mad = float(np.median(np.abs(vals - d))) * 1.4826
            return d, max(self.sigma_d_floor_px, mad / np.sqrt(max(vals.size / 50.0, 1.0)))
        x, y = np.array(cu) - u_edge, np.array(med)
        A = np.column_stack([np.ones_like(x), x])
        coef = np.linalg.lstsq(A, y, rcond=None)[0]
        r = y - A @ coef
        keep = np.abs(r) <= max(3.0 * 1.4826 * float(np.median(np.abs(r))), 0.25)
        if keep.sum() >= 3:
            coef = np.linalg.lstsq(A[keep], y[keep], rcond=None)[0]
            r = y[keep] - A[keep] @ coef
            A = A[keep]
        s2 = max(float(r @ r) / max(r.size - 2, 1), 0.05**2)
        var0 = float(s2 * np.linalg.inv(A.T @ A)[0, 0])
        return float(coef[0]), float(max(self.sigma_d_floor_px, np.sqrt(var0)))

    def _segments(
        self, rows: FloatArray, ok: NDArray[np.bool_], jumps: NDArray[np.int64]
    ) -> list[SkylineSegment]:
        W = rows.size
        cut = np.zeros(W + 1, dtype=bool)
        cut[jumps + 1] = True
        valid = ok.copy()
        valid[: self.border_px] = False
        valid[W - self.border_px :] = False
        label = np.cumsum(cut[:W] | ~valid)  # runs of valid columns between jumps
        out: list[SkylineSegment] = []
        for lab in np.unique(label[valid]):
            idx = np.flatnonzero(valid & (label == lab))
            if idx.size >= self.min_segment_px:
                self._split(idx, rows, out)
        return out

    def _split(self, idx: NDArray[np.int64], rows: FloatArray, out: list[SkylineSegment]) -> None:
        """Douglas-Peucker on the profile; fit the straight pieces."""
        stack = [idx]
        while stack:
            part = stack.pop()
            if part.size < self.min_segment_px:
                continue
            u, v = part.astype(np.float64), rows[part]
            chord = v[0] + (v[-1] - v[0]) * (u - u[0]) / max(u[-1] - u[0], 1.0)
            dev = np.abs(v - chord)
            k = int(np.argmax(dev))
            if dev[k] > self.line_tol_px and 2 <= k <= part.size - 3:
                stack.extend([part[: k + 1], part[k:]])
                continue
            seg = self._fit(part, rows)
            if seg.rmse_px <= self.line_tol_px:
                out.append(seg)
            elif part.size >= 2 * self.min_segment_px:
                stack.extend([part[: part.size // 2], part[part.size // 2 :]])
        out.sort(key=lambda s: s.u0)

    def _fit(self, part: NDArray[np.int64], rows: FloatArray) -> SkylineSegment:
        u = part.astype(np.float64) - self.camera.cx_px
        A = np.column_stack([np.ones_like(u), u])
        ata = A.T @ A
        coef = np.linalg.solve(ata, A.T @ rows[part])
        r = rows[part] - A @ coef
        s2 = max(float(r @ r) / max(u.size - 2, 1), 1.0 / 12.0)  # at least the row quantisation
        cov = np.asarray(s2 * np.linalg.inv(ata), dtype=np.float64)
        return SkylineSegment(
            int(part[0]), int(part[-1]), float(coef[0]), float(coef[1]), cov, float(np.sqrt(np.mean(r * r)))
        )

    def _vanishing_point(
        self, seg: SkylineSegment, tilt: CameraTilt | None = None
    ) -> VanishingPointObservation:
        """``theta_vp = atan2(f m, cy - a)`` modulo pi (level camera), with its std from the fit covariance.

        With a tilt, the skyline ``v = a + m (u - cx)`` meets the horizon line at the vanishing point; its
        ray, rotated to the level frame (``R^T K^-1 p``), gives ``theta_vp = atan2(Z, X)`` modulo pi."""
        f, cam = self.camera.focal_px, self.camera
        N, X = f * seg.slope, cam.cy_px - seg.a_px
        q = N * N + X * X
        J = np.array([N / q, f * X / q])  # d theta / d(a, m) (level formula; the tilt barely changes it)
        sigma = float(np.sqrt(max(J @ seg.cov @ J, 0.0) + self.sigma_theta_floor_rad**2))
        if tilt is None or tilt.is_level:
            theta = float(np.arctan2(N, X) % np.pi)
            u_vp = cam.cx_px + X / seg.slope if seg.slope != 0 else float("inf")
            return VanishingPointObservation(theta, sigma, float(u_vp), seg)
        h = tilt.horizon_rows(cam, np.array([cam.cx_px - 100.0, cam.cx_px + 100.0]))
        far = [cam.cx_px + 100.0, seg.a_px + 100.0 * seg.slope, 1.0]
        sky_line = np.cross([cam.cx_px, seg.a_px, 1.0], far)
        hor_line = np.cross([cam.cx_px - 100.0, h[0], 1.0], [cam.cx_px + 100.0, h[1], 1.0])
        vp = np.cross(sky_line, hor_line)
        ray = np.array([(vp[0] - cam.cx_px * vp[2]) / f, (vp[1] - cam.cy_px * vp[2]) / f, vp[2]])
        lev = tilt.R.T @ ray
        theta = float(np.arctan2(lev[2], lev[0]) % np.pi)
        u_vp = cam.cx_px + f * lev[0] / lev[2] if abs(lev[2]) > 1e-12 else float("inf")
        return VanishingPointObservation(theta, sigma, float(u_vp), seg)
