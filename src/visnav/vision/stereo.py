"""Disparity by SAD block matching (paper 000-1, "Stereo vision": area-based SAD matching).

Conventions
-----------
Images are ``(row, col)`` arrays of a *rectified* pair: a left pixel ``(v, u)`` matches the right pixel
``(v, u - d)`` with disparity ``d >= 0`` [px]. Camera frame (:class:`StereoCamera`): x right, y down,
z forward (optical axis), origin at the left camera; depth ``Z = f * b / d``.

* :class:`SADStereo` is OpenCV's ``StereoBM`` (a sum of absolute differences over a square window
  on x-Sobel pre-filtered images, winner-take-all, sub-pixel parabola) with every parameter exposed.
* :class:`SGBMStereo` is OpenCV's ``StereoSGBM`` (Hirschmueller's semi-global matching), for comparison.
* :func:`sad_disparity_reference` is the textbook vectorised NumPy SAD: one box-filtered absolute
  difference image per disparity, arg-min over the cost volume. Tests check ``StereoBM`` against it.

Each returns a :class:`DisparityMap`: float32 disparity plus a boolean ``valid`` mask. Pixels with no
disparity hold 0.0 and ``valid == False``; there are never NaNs.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import cv2
import numpy as np
from numpy.typing import NDArray

from visnav.errors import ConfigError, check_positive

__all__ = [
    "CameraTilt",
    "DisparityMap",
    "SADStereo",
    "SGBMStereo",
    "StereoCamera",
    "as_gray_u8",
    "check_pair",
    "sad_disparity_reference",
    "xsobel_prefilter",
]

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class StereoCamera:
    """Intrinsics of a rectified stereo pair (both cameras share them; left camera is the origin).

    Parameters
    ----------
    focal_px : float
        Focal length ``f`` [px] (square pixels).
    baseline_m : float
        Distance between the optical centres ``b`` [m]; the right camera sits at ``x = +b``.
    cx_px, cy_px : float
        Principal point (column, row) [px].
    width_px, height_px : int, optional
        Image size, for bounds checks and rendering (0 = unknown).
    """

    focal_px: float
    baseline_m: float
    cx_px: float
    cy_px: float
    width_px: int = 0
    height_px: int = 0

    def __post_init__(self) -> None:
        check_positive("focal_px", self.focal_px)
        check_positive("baseline_m", self.baseline_m)
        for name in ("cx_px", "cy_px"):
            value = getattr(self, name)
            if not np.isfinite(value):
                raise ConfigError(f"{name} ({value!r}) must be finite")

    @property
    def fb(self) -> float:
        """``f * b`` [px m]: disparity = fb / depth."""
        return self.focal_px * self.baseline_m

    def depth_m(self, disparity_px: NDArray) -> FloatArray:
        """Depth ``Z = f b / d`` [m]; ``inf`` where ``d <= 0``."""
        d = np.asarray(disparity_px, dtype=float)
        with np.errstate(divide="ignore"):
            return np.where(d > 0, self.fb / np.where(d > 0, d, 1.0), np.inf)

    def disparity_px(self, depth_m: NDArray) -> FloatArray:
        """Disparity ``d = f b / Z`` [px] of points at depth ``Z`` [m] (0 where ``Z`` is infinite)."""
        z = np.asarray(depth_m, dtype=float)
        return np.where(np.isfinite(z) & (z > 0), self.fb / np.where(z > 0, z, 1.0), 0.0)

    def points_m(self, u_px: NDArray, v_px: NDArray, disparity_px: NDArray) -> FloatArray:
        """Triangulate pixels ``(u, v)`` with disparity ``d > 0`` to camera-frame points, shape (..., 3)."""
        u, v, d = (np.asarray(a, dtype=float) for a in (u_px, v_px, disparity_px))
        z = self.fb / d
        return np.stack([(u - self.cx_px) * z / self.focal_px, (v - self.cy_px) * z / self.focal_px, z], -1)

    def vertical_plane_line(self, normal_xz: NDArray, offset_m: float) -> tuple[float, float]:
        """The disparity-space line ``d = alpha + beta * (u - cx)`` of a vertical plane.

        The plane is ``n_x X + n_z Z = offset`` in the camera frame (vertical: no Y term). Substituting
        ``X = (u - cx) Z / f`` gives ``1/Z = (n_z + n_x (u - cx)/f) / offset``, so with ``d = f b / Z``:
        ``alpha = f b n_z / offset`` and ``beta = b n_x / offset`` (the paper's ``y = alpha + beta x``).
        """
        n = np.asarray(normal_xz, dtype=float)
        if n.shape != (2,) or not np.all(np.isfinite(n)) or offset_m == 0 or not np.isfinite(offset_m):
            raise ConfigError("vertical_plane_line needs a finite normal (n_x, n_z) and a non-zero offset")
        return float(self.fb * n[1] / offset_m), float(self.baseline_m * n[0] / offset_m)


@dataclass(frozen=True)
class CameraTilt:
    """Pitch and roll of a stereo head against the level (gravity) frame, both cameras alike.

    ``R = Rz(roll) Rx(pitch)`` takes level-frame coordinates (x right, y down, z forward, camera at the
    origin) to the tilted camera's; positive pitch raises the optical axis (the horizon moves down in the
    image), positive roll turns the image clockwise as seen from behind the camera. A rectified pair
    stays rectified (the baseline is the tilted x axis). Used by the horizon, the height cut of the walls
    and the vanishing points, and to bring corner and wall samples to the level frame the map models use.
    """

    pitch_rad: float = 0.0
    roll_rad: float = 0.0

    @property
    def is_level(self) -> bool:
        return abs(self.pitch_rad) < 1e-12 and abs(self.roll_rad) < 1e-12

    @property
    def R(self) -> FloatArray:
        cp, sp = np.cos(self.pitch_rad), np.sin(self.pitch_rad)
        cr, sr = np.cos(self.roll_rad), np.sin(self.roll_rad)
        Rx = np.array([[1.0, 0.0, 0.0], [0.0, cp, sp], [0.0, -sp, cp]])
        Rz = np.array([[cr, sr, 0.0], [-sr, cr, 0.0], [0.0, 0.0, 1.0]])
        return Rz @ Rx

    def horizon_rows(self, camera: StereoCamera, u_px: NDArray) -> FloatArray:
        """Image row of the horizon (level directions) at raw columns ``u_px``."""
        if self.is_level:
            return np.full(np.shape(u_px), camera.cy_px, dtype=float)
        R = self.R
        # the horizon is the image of the level plane y = 0: its normal in the tilted frame is R e_y
        n = R @ np.array([0.0, 1.0, 0.0])
        f = camera.focal_px
        x = (np.asarray(u_px, dtype=float) - camera.cx_px) / f
        # n . (x, y, 1) = 0  ->  y = -(n_x x + n_z) / n_y
        return camera.cy_px + f * (-(n[0] * x + n[2]) / n[1])

    def to_level(self, camera: StereoCamera, u_px: NDArray, v_px: NDArray, d_px: NDArray) -> tuple[
        FloatArray, FloatArray, FloatArray
    ]:
        """Pixels ``(u, v, d)`` of the tilted camera as the level camera at the same centre sees them:
        ``(u, v, d)`` of ``R^T`` times the triangulated point (``d`` from the level depth)."""
        u, v, d = (np.asarray(a, dtype=float) for a in (u_px, v_px, d_px))
        if self.is_level:
            return u, v, d
        f = camera.focal_px
        z = camera.fb / np.maximum(d, 1e-9)
        pts = np.stack([(u - camera.cx_px) * z / f, (v - camera.cy_px) * z / f, z], axis=-1)
        lev = pts @ self.R  # rows: R^T p
        zl = np.maximum(lev[..., 2], 1e-9)
        return camera.cx_px + f * lev[..., 0] / zl, camera.cy_px + f * lev[..., 1] / zl, camera.fb / zl

    def height_above_camera_m(self, camera: StereoCamera, u_px: NDArray, v_px: NDArray,
                              d_px: NDArray) -> FloatArray:
        """Height of triangulated pixels above the camera centre in the level frame [m] (up positive)."""
        u, v, d = (np.asarray(a, dtype=float) for a in (u_px, v_px, d_px))
        f = camera.focal_px
        z = camera.fb / np.maximum(d, 1e-9)
        if self.is_level:
            return -(v - camera.cy_px) * z / f
        R = self.R
        x, y = (u - camera.cx_px) * z / f, (v - camera.cy_px) * z / f
        return -(R[0, 1] * x + R[1, 1] * y + R[2, 1] * z)


@dataclass(frozen=True)
class DisparityMap:
    """A left-view disparity image.

    Attributes
    ----------
    disparity : ndarray of shape (H, W), float32
        Disparity [px]; 0.0 where not ``valid``.
    valid : ndarray of shape (H, W), bool
        Pixels where the matcher returned a disparity.
    """

    disparity: NDArray[np.float32]
    valid: NDArray[np.bool_]

    @property
    def shape(self) -> tuple[int, int]:
        return self.disparity.shape  # type: ignore[return-value]

    @property
    def density(self) -> float:
        """Fraction of valid pixels."""
        return float(self.valid.mean()) if self.valid.size else 0.0

    @classmethod
    def from_opencv(cls, raw: NDArray[np.int16], min_disparity: int) -> DisparityMap:
        """Convert OpenCV's fixed-point (x16) output; values below ``min_disparity`` mean "no match"."""
        valid = raw >= 16 * min_disparity
        disp = np.where(valid, raw.astype(np.float32) / 16.0, np.float32(0.0)).astype(np.float32)
        return cls(disp, valid)


def as_gray_u8(image: NDArray, name: str = "image") -> NDArray[np.uint8]:
    """An 8-bit single-channel view of ``image`` (H, W) or (H, W, 3|4).

    uint8 is used as is; colour is converted with the ITU-R 601 weights (channel order does not matter
    much for matching, RGB assumed); floats are taken as [0, 1] when their maximum is <= 1, else
    [0, 255]. Other dtypes, empty or non-finite images raise :class:`ConfigError`.
    """
    img = np.asarray(image)
    if img.ndim == 3 and img.shape[2] in (3, 4):
        img = img[..., :3]
    elif img.ndim != 2:
        raise ConfigError(f"{name} must have shape (H, W) or (H, W, 3), got {img.shape}")
    if img.size == 0:
        raise ConfigError(f"{name} is empty")
    if img.dtype != np.uint8:
        if img.dtype.kind not in "fiu":
            raise ConfigError(f"{name} has unsupported dtype {img.dtype}")
        f = img.astype(np.float64)
        if not np.all(np.isfinite(f)):
            raise ConfigError(f"{name} has non-finite pixels")
        if img.dtype.kind == "f" and f.max() <= 1.0:
            f = f * 255.0
        img = np.clip(np.rint(f), 0, 255).astype(np.uint8)
    if img.ndim == 3:
        img = cv2.cvtColor(np.ascontiguousarray(img), cv2.COLOR_RGB2GRAY)
    return np.ascontiguousarray(img)


def _as_rgb_u8(image: NDArray, name: str) -> NDArray[np.uint8]:
    img = np.asarray(image)[..., :3]
    if img.dtype != np.uint8:
        g = as_gray_u8(img[..., 0], name)  # validates values; convert each channel alike
        img = np.stack([g] + [as_gray_u8(img[..., c], name) for c in (1, 2)], axis=-1)
    return np.ascontiguousarray(img)


def check_pair(left: NDArray, right: NDArray) -> tuple[NDArray[np.uint8], NDArray[np.uint8]]:
    """Grey uint8 versions of a stereo pair; images of different sizes raise :class:`ConfigError`."""
    if np.shape(left)[:2] != np.shape(right)[:2]:
        raise ConfigError(
            f"stereo images differ in size: left {np.shape(left)[1]}x{np.shape(left)[0]}, "
            f"right {np.shape(right)[1]}x{np.shape(right)[0]} (width x height); a rectified pair is needed"
        )
    return as_gray_u8(left, "left image"), as_gray_u8(right, "right image")


def _check_num_disparities(n: int) -> None:
    if n <= 0 or n % 16:
        raise ConfigError(f"num_disparities ({n}) must be a positive multiple of 16")


def _check_block(block_size: int, low: int, high: int) -> None:
    if block_size % 2 == 0 or not low <= block_size <= high:
        raise ConfigError(f"block_size ({block_size}) must be odd and in [{low}, {high}]")


class SADStereo:
    """SAD block matching: OpenCV ``StereoBM`` with its parameters exposed.

    Parameters
    ----------
    num_disparities : int, default=64
        Disparity search range ``[min_disparity, min_disparity + num_disparities)`` [px]; multiple of 16.
    block_size : int, default=9
        Side of the square SAD window [px]; odd, 5..255.
    min_disparity : int, default=0
    prefilter : {"xsobel", "normalized"}, default="xsobel"
        Pre-filter: clipped horizontal Sobel, or local mean/contrast normalisation.
    prefilter_size : int, default=9
        Window of the "normalized" pre-filter (odd, 5..255).
    prefilter_cap : int, default=31
        Clip of the pre-filtered values (1..63).
    texture_threshold : int, default=10
        Minimum summed pre-filtered texture in the window; flatter windows are left invalid.
    uniqueness_ratio : int, default=15
        Reject when the second best cost is within this percentage of the best.
    speckle_window_size : int, default=0
        Remove connected blobs of at most this many pixels (0 = off).
    speckle_range : int, default=0
        Disparity variation [px] inside a blob for speckle filtering.
    disp12_max_diff : int, default=-1
        Left-right consistency tolerance [px] (-1 = off).

    Examples
    --------
    >>> rng = np.random.default_rng(0)
    >>> right = (rng.random((60, 120)) * 255).astype(np.uint8)
    >>> left = np.roll(right, 7, axis=1)
    >>> dm = SADStereo(num_disparities=16, block_size=7).compute(left, right)
    >>> float(np.median(dm.disparity[dm.valid]))
    7.0
    """

    def __init__(
        self,
        *,
        num_disparities: int = 64,
        block_size: int = 9,
        min_disparity: int = 0,
        prefilter: Literal["xsobel", "normalized"] = "xsobel",
        prefilter_size: int = 9,
        prefilter_cap: int = 31,
        texture_threshold: int = 10,
        uniqueness_ratio: int = 15,
        speckle_window_size: int = 0,
        speckle_range: int = 0,
        disp12_max_diff: int = -1,
    ) -> None:
        self.num_disparities = num_disparities
        self.block_size = block_size
        self.min_disparity = min_disparity
        self.prefilter = prefilter
        self.prefilter_size = prefilter_size
        self.prefilter_cap = prefilter_cap
        self.texture_threshold = texture_threshold
        self.uniqueness_ratio = uniqueness_ratio
        self.speckle_window_size = speckle_window_size
        self.speckle_range = speckle_range
        self.disp12_max_diff = disp12_max_diff
        self._matcher = self._build()

    def _build(self) -> cv2.StereoBM:
        _check_num_disparities(self.num_disparities)
        _check_block(self.block_size, 5, 255)
        if self.prefilter not in ("xsobel", "normalized"):
            raise ConfigError(f"prefilter ({self.prefilter!r}) must be 'xsobel' or 'normalized'")
        if self.prefilter_size % 2 == 0 or not 5 <= self.prefilter_size <= 255:
            raise ConfigError(f"prefilter_size ({self.prefilter_size}) must be odd and in [5, 255]")
        if not 1 <= self.prefilter_cap <= 63:
            raise ConfigError(f"prefilter_cap ({self.prefilter_cap}) must be in [1, 63]")
        for name in ("texture_threshold", "uniqueness_ratio", "speckle_window_size", "speckle_range"):
            if getattr(self, name) < 0:
                raise ConfigError(f"{name} ({getattr(self, name)}) must be >= 0")
        bm = cv2.StereoBM.create(numDisparities=self.num_disparities, blockSize=self.block_size)
        bm.setMinDisparity(self.min_disparity)
        bm.setPreFilterType(
            cv2.STEREO_BM_PREFILTER_XSOBEL
            if self.prefilter == "xsobel"
            else cv2.STEREO_BM_PREFILTER_NORMALIZED_RESPONSE
        )
        bm.setPreFilterSize(self.prefilter_size)
        bm.setPreFilterCap(self.prefilter_cap)
        bm.setTextureThreshold(self.texture_threshold)
        bm.setUniquenessRatio(self.uniqueness_ratio)
        bm.setSpeckleWindowSize(self.speckle_window_size)
        bm.setSpeckleRange(self.speckle_range)
        bm.setDisp12MaxDiff(self.disp12_max_diff)
        return bm

    def compute(self, left: NDArray, right: NDArray) -> DisparityMap:
        """Left-view disparity of a rectified pair (grey or colour; same size, else ConfigError)."""
        lg, rg = check_pair(left, right)
        raw = np.asarray(self._matcher.compute(lg, rg), dtype=np.int16)
        return DisparityMap.from_opencv(raw, self.min_disparity)

    def __repr__(self) -> str:
        return f"SADStereo(num_disparities={self.num_disparities}, block_size={self.block_size})"


class SGBMStereo:
    """Semi-global matching: OpenCV ``StereoSGBM`` (for comparison with :class:`SADStereo`).

    Parameters
    ----------
    num_disparities : int, default=64
        Multiple of 16.
    block_size : int, default=3
        Odd, 1..11 (matching block side).
    min_disparity : int, default=0
    p1, p2 : int or None
        Smoothness penalties for disparity changes of 1 and > 1 px; default ``8 cn bs^2`` and
        ``32 cn bs^2`` with ``cn`` the number of channels matched (OpenCV's stereo_match sample).
    color : bool, default=True
        Match colour images on all three channels (as OpenCV's sample does); grey input stays grey.
    mode : {"sgbm", "hh", "sgbm_3way", "hh4"}, default="hh"
        "hh" is the full 8-direction Hirschmueller variant; "sgbm" uses 5 directions.
    uniqueness_ratio : int, default=10
    speckle_window_size : int, default=100
    speckle_range : int, default=2
    disp12_max_diff : int, default=1
    prefilter_cap : int, default=63
    """

    _MODES = {
        "sgbm": cv2.STEREO_SGBM_MODE_SGBM,
        "hh": cv2.STEREO_SGBM_MODE_HH,
        "sgbm_3way": cv2.STEREO_SGBM_MODE_SGBM_3WAY,
        "hh4": cv2.STEREO_SGBM_MODE_HH4,
    }

    def __init__(
        self,
        *,
        num_disparities: int = 64,
        block_size: int = 3,
        min_disparity: int = 0,
        p1: int | None = None,
        p2: int | None = None,
        mode: Literal["sgbm", "hh", "sgbm_3way", "hh4"] = "hh",
        uniqueness_ratio: int = 10,
        speckle_window_size: int = 100,
        speckle_range: int = 2,
        disp12_max_diff: int = 1,
        prefilter_cap: int = 63,
        color: bool = True,
    ) -> None:
        self.num_disparities = num_disparities
        self.block_size = block_size
        self.min_disparity = min_disparity
        self.color = color
        self.p1 = p1
        self.p2 = p2
        self.mode = mode
        self.uniqueness_ratio = uniqueness_ratio
        self.speckle_window_size = speckle_window_size
        self.speckle_range = speckle_range
        self.disp12_max_diff = disp12_max_diff
        self.prefilter_cap = prefilter_cap
        self._matcher = self._build()

    def _build(self) -> cv2.StereoSGBM:
        _check_num_disparities(self.num_disparities)
        _check_block(self.block_size, 1, 11)
        if self.mode not in self._MODES:
            raise ConfigError(f"mode ({self.mode!r}) must be one of {sorted(self._MODES)}")
        self._penalties(1)
        return cv2.StereoSGBM.create(
            minDisparity=self.min_disparity,
            numDisparities=self.num_disparities,
            blockSize=self.block_size,
            disp12MaxDiff=self.disp12_max_diff,
            preFilterCap=self.prefilter_cap,
            uniquenessRatio=self.uniqueness_ratio,
            speckleWindowSize=self.speckle_window_size,
            speckleRange=self.speckle_range,
            mode=self._MODES[self.mode],
        )

    def _penalties(self, channels: int) -> tuple[int, int]:
        area = self.block_size * self.block_size
        p1 = 8 * channels * area if self.p1 is None else self.p1
        p2 = 32 * channels * area if self.p2 is None else self.p2
        if not 0 <= p1 < p2:
            raise ConfigError(f"p1 ({p1}) and p2 ({p2}) must satisfy 0 <= p1 < p2")
        return p1, p2

    def compute(self, left: NDArray, right: NDArray) -> DisparityMap:
        """Left-view disparity of a rectified pair (grey or colour; same size, else ConfigError)."""
        lg, rg = check_pair(left, right)
        if self.color and np.ndim(left) == 3 and np.ndim(right) == 3:
            lg, rg = _as_rgb_u8(left, "left image"), _as_rgb_u8(right, "right image")
        p1, p2 = self._penalties(3 if lg.ndim == 3 else 1)
        self._matcher.setP1(p1)
        self._matcher.setP2(p2)
        raw = np.asarray(self._matcher.compute(lg, rg), dtype=np.int16)
        return DisparityMap.from_opencv(raw, self.min_disparity)

    def __repr__(self) -> str:
        return f"SGBMStereo(num_disparities={self.num_disparities}, block_size={self.block_size})"


def xsobel_prefilter(gray: NDArray[np.uint8], cap: int = 31) -> NDArray[np.int16]:
    """StereoBM's x-Sobel pre-filter: ``clip(sobel_x, -cap, cap) + cap``, values in ``[0, 2 cap]``.

    Borders are replicated (as in OpenCV's ``prefilterXSobel``).
    """
    dx = cv2.Sobel(
        np.asarray(gray, dtype=np.int16), cv2.CV_16S, 1, 0, ksize=3, borderType=cv2.BORDER_REPLICATE
    )
    return (np.clip(dx, -cap, cap) + cap).astype(np.int16)


def sad_disparity_reference(
    left: NDArray,
    right: NDArray,
    max_disp: int,
    block: int,
    *,
    prefilter_cap: int | None = 31,
) -> DisparityMap:
    """Textbook SAD stereo in NumPy: winner-take-all over box-filtered absolute differences.

    ``C(v, u, d) = sum_{window} |L(v', u') - R(v', u' - d)|`` for ``d = 0 .. max_disp - 1`` (the paper's
    SAD), ``d*(v, u) = argmin_d C``. With ``prefilter_cap`` set the images are first x-Sobel filtered
    and clipped as in StereoBM (:func:`xsobel_prefilter`), so the two can be compared; ``None`` uses raw
    intensities. Integer disparities; pixels whose window leaves the image or whose ``u - d`` would
    leave the right image for some searched ``d`` are invalid (as in StereoBM).

    Memory is ``O(H W)`` per disparity (one cost slice at a time), time ``O(H W max_disp)``.
    """
    lg, rg = check_pair(left, right)
    if max_disp < 1:
        raise ConfigError(f"max_disp ({max_disp}) must be >= 1")
    if block < 1 or block % 2 == 0:
        raise ConfigError(f"block ({block}) must be an odd number >= 1")
    if prefilter_cap is not None:
        lf, rf = xsobel_prefilter(lg, prefilter_cap), xsobel_prefilter(rg, prefilter_cap)
    else:
        lf, rf = lg.astype(np.int16), rg.astype(np.int16)
    h, w = lf.shape
    lf32, rf32 = lf.astype(np.float32), rf.astype(np.float32)
    best = np.full((h, w), np.inf, dtype=np.float32)
    best_d = np.zeros((h, w), dtype=np.float32)
    diff = np.empty((h, w), dtype=np.float32)
    for d in range(max_disp):  # one vectorised slice of the cost volume per disparity
        diff[:, d:] = np.abs(lf32[:, d:] - rf32[:, : w - d])
        diff[:, :d] = 255.0
        cost = cv2.boxFilter(
            diff, cv2.CV_32F, (block, block), normalize=False, borderType=cv2.BORDER_REPLICATE
        )
        better = cost < best
        best[better] = cost[better]
        best_d[better] = d
    r = block // 2
    valid = np.zeros((h, w), dtype=bool)
    valid[r : h - r, max(r, max_disp - 1 + r) : w - r] = True
    return DisparityMap(np.where(valid, best_d, np.float32(0.0)).astype(np.float32), valid)
