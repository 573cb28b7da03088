"""Detect the red-LED teaching device in the omnidirectional image (Iwase, Miura, Shirai, "Route Teaching":
"the robot repeatedly detects the device ... by using a simple color-based detection algorithm, and
calculates its relative position in the robot coordinates").

Colour rule (HSV, OpenCV's hue in [0, 180)): hue within ``hue_tolerance`` of red (0/180), or, when the task
model's LED object model gives one, inside ``hue_range_deg`` (degrees in [0, 360), wrapping through 0 when
low > high, e.g. ``(345, 15)``); saturation and value above their thresholds. The largest connected red blob
(at least ``min_pixels``) is the device; its column gives the bearing (circular mean, so a blob across the
panorama's seam works), and its row the elevation ``e``; with the camera at ``camera.height_m`` and the
device held at ``device_height_m`` the horizontal range is ``(device_height_m - camera.height_m) / tan(e)``
(valid while ``e != 0``).
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
from numpy.typing import ArrayLike, NDArray

from visnav.errors import ConfigError, check_positive
from visnav.vision.robot_cameras import OmniCamera

__all__ = ["LedDetection", "NoLed", "LedTracker"]


@dataclass(frozen=True)
class LedDetection:
    """The device seen: bearing [rad, robot frame], range [m] (NaN if the elevation is too flat), pixels."""

    bearing_rad: float
    range_m: float
    n_pixels: int
    centroid_colrow: tuple[float, float]

    def __bool__(self) -> bool:
        return True

    def xy_robot(self) -> NDArray[np.float64]:
        """Device position in the robot frame (2,) [m]."""
        return self.range_m * np.array([np.cos(self.bearing_rad), np.sin(self.bearing_rad)])


@dataclass(frozen=True)
class NoLed:
    """The device was not found; falsy, with the reason."""

    reason: str

    def __bool__(self) -> bool:
        return False


@dataclass(frozen=True, kw_only=True)
class LedTracker:
    """Colour-based detector of the red LED device (see the module docstring)."""

    camera: OmniCamera
    device_height_m: float = 1.0
    hue_tolerance: int = 10
    hue_range_deg: tuple[float, float] | None = None
    min_saturation: int = 120
    min_value: int = 120
    min_pixels: int = 1
    min_elevation_rad: float = float(np.deg2rad(1.0))

    def __post_init__(self) -> None:
        check_positive("device_height_m", self.device_height_m)
        if not 0 < self.hue_tolerance < 90:
            raise ConfigError(f"hue_tolerance ({self.hue_tolerance!r}) must be in (0, 90)")
        if self.hue_range_deg is not None:
            lo, hi = self.hue_range_deg
            if not (0.0 <= lo < 360.0 and 0.0 <= hi <= 360.0) or lo == hi:
                raise ConfigError(f"hue_range_deg ({self.hue_range_deg!r}) must be (low, high) in [0, 360)")
        if not 0 <= self.min_saturation <= 255:
            raise ConfigError(f"min_saturation ({self.min_saturation!r}) must be in [0, 255]")
        if self.min_pixels < 1:
            raise ConfigError(f"min_pixels ({self.min_pixels!r}) must be >= 1")

    def mask(self, image: ArrayLike) -> NDArray[np.bool_]:
        """Red pixels of a BGR ``uint8`` image (H, W, 3)."""
        img = np.asarray(image)
        if img.ndim != 3 or img.shape[2] != 3 or img.dtype != np.uint8:
            raise ConfigError(f"omni image must be BGR uint8 (H, W, 3), got {img.dtype} {img.shape}")
        hsv = cv2.cvtColor(img, cv2.COLOR_BGR2HSV)
        h, s, v = hsv[..., 0].astype(float) * 2.0, hsv[..., 1], hsv[..., 2]  # hue in degrees
        if self.hue_range_deg is None:
            tol = 2.0 * self.hue_tolerance
            hue_ok = (h <= tol) | (h >= 360.0 - tol)
        else:
            lo, hi = self.hue_range_deg
            hue_ok = (h >= lo) & (h <= hi) if lo < hi else (h >= lo) | (h <= hi)
        return hue_ok & (s >= self.min_saturation) & (v >= self.min_value)

    def detect(self, image: ArrayLike) -> LedDetection | NoLed:
        img = np.asarray(image)
        if img.shape[:2] != (self.camera.height_px, self.camera.width_px):
            raise ConfigError(
                f"omni image is {img.shape[1]}x{img.shape[0]}, camera model says "
                f"{self.camera.width_px}x{self.camera.height_px}"
            )
        m = self.mask(img)
        if not m.any():
            return NoLed("no red pixels in the omnidirectional image")
        n, labels, stats, _ = cv2.connectedComponentsWithStats(m.astype(np.uint8), connectivity=8)
        areas = stats[1:, cv2.CC_STAT_AREA]
        k = 1 + int(np.argmax(areas))
        if areas[k - 1] < self.min_pixels:
            return NoLed(f"largest red blob has {int(areas[k - 1])} pixels (< {self.min_pixels})")
        rows, cols = np.nonzero(labels == k)
        # a blob cut by the seam is two components; join the other part if it touches the opposite edge
        if cols.min() == 0 or cols.max() == self.camera.width_px - 1:
            rows, cols = np.nonzero(m)
        bearings = self.camera.bearings()[cols]
        bearing = float(np.arctan2(np.sin(bearings).mean(), np.cos(bearings).mean()))
        row = float(rows.mean())
        elev = float(self.camera.elevation_of_row(row))
        dz = self.device_height_m - self.camera.height_m
        if abs(elev) < self.min_elevation_rad or np.sign(elev) != np.sign(dz):
            rng = float("nan")
        else:
            rng = float(dz / np.tan(elev))
        col = float(self.camera.column_of(bearing))
        return LedDetection(
            bearing_rad=bearing, range_m=rng, n_pixels=int(rows.size), centroid_colrow=(col, row)
        )
