"""KITTI raw drives (Geiger et al., IJRR 2013): grey stereo pairs, OXTS GPS/IMU, calibration.

Layout (any folder of it; ``calib_cam_to_cam.txt`` in the drive folder or its parent, as KITTI ships it)::

    DRIVE/image_00/data/0000000000.png   left grey    DRIVE/image_00/timestamps.txt
    DRIVE/image_01/data/0000000000.png   right grey
    DRIVE/oxts/data/0000000000.txt       30 numbers: lat lon alt roll pitch yaw vn ve vf vl vu ax ay az af al
                                         au wx wy wz wf wl wu pos_accuracy vel_accuracy navstat numsats
                                         posmode velmode orimode
    DRIVE/oxts/timestamps.txt
    calib_cam_to_cam.txt                 S_xx K_xx D_xx R_xx T_xx S_rect_xx R_rect_xx P_rect_xx

Images the size of ``S_rect_00`` are taken as rectified (the ``_sync`` release); images the size of
``S_00`` (``_extract``) are rectified here with OpenCV (``initUndistortRectifyMap`` from ``K``, ``D``,
``R_rect`` and ``P_rect`` of each camera). OXTS angles: roll (positive: left side up), pitch (positive:
front down), yaw (0 = east, counter-clockwise), as the devkit documents them.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from datetime import datetime
from pathlib import Path

import cv2
import numpy as np
from numpy.typing import NDArray

from visnav.errors import DataFormatError, DataNotFoundError
from visnav.vision.stereo import StereoCamera

FloatArray = NDArray[np.float64]

__all__ = ["KittiCalibration", "KittiDrive", "read_calib_cam_to_cam", "read_kitti_drive", "read_timestamps"]

OXTS_FIELDS = 30


@dataclass(frozen=True)
class KittiCalibration:
    """The parts of ``calib_cam_to_cam.txt`` for cameras 00 (left) and 01 (right)."""

    values: dict[str, FloatArray] = field(repr=False)
    path: Path = Path()

    def get(self, key: str, shape: tuple[int, ...]) -> FloatArray:
        if key not in self.values:
            raise DataFormatError(self.path, f"missing field {key!r}")
        v = self.values[key]
        if v.size != int(np.prod(shape)):
            raise DataFormatError(
                self.path, f"field {key!r} has {v.size} numbers, expected {int(np.prod(shape))}"
            )
        return v.reshape(shape)

    @property
    def rect_size(self) -> tuple[int, int]:
        w, h = self.get("S_rect_00", (2,))
        return int(round(w)), int(round(h))

    @property
    def raw_size(self) -> tuple[int, int]:
        w, h = self.get("S_00", (2,))
        return int(round(w)), int(round(h))

    def stereo_camera(self) -> StereoCamera:
        """The rectified pair: ``f``, ``cx``, ``cy`` of ``P_rect_00``; baseline ``-P_rect_01[0, 3] / f``
        (relative to ``P_rect_00``'s own offset)."""
        p0, p1 = self.get("P_rect_00", (3, 4)), self.get("P_rect_01", (3, 4))
        f = float(p0[0, 0])
        base = float((p0[0, 3] - p1[0, 3]) / f)
        if not base > 0:
            raise DataFormatError(self.path, f"P_rect_01 gives a baseline of {base:.3f} m; expected > 0")
        w, h = self.rect_size
        return StereoCamera(f, base, float(p0[0, 2]), float(p0[1, 2]), w, h)

    def rectify_maps(self, cam: str) -> tuple[NDArray[np.float32], NDArray[np.float32]]:
        """``(map_x, map_y)`` of camera ``"00"`` or ``"01"`` for ``cv2.remap`` (raw -> rectified)."""
        K = self.get(f"K_{cam}", (3, 3))
        D = self.values.get(f"D_{cam}", np.zeros(5))
        R = self.get(f"R_rect_{cam}", (3, 3))
        P = self.get(f"P_rect_{cam}", (3, 4))
        mx, my = cv2.initUndistortRectifyMap(K, D, R, P, self.rect_size, cv2.CV_32FC1)
        return mx, my


def read_calib_cam_to_cam(path: str | Path) -> KittiCalibration:
    """Parse ``key: numbers`` lines (``calib_time`` and other non-numeric lines are skipped)."""
    p = Path(path)
    if not p.is_file():
        raise DataNotFoundError(f"KITTI calibration {p} does not exist")
    vals: dict[str, FloatArray] = {}
    for i, line in enumerate(p.read_text(encoding="utf-8", errors="replace").splitlines(), start=1):
        if ":" not in line:
            continue
        key, _, rest = line.partition(":")
        try:
            vals[key.strip()] = np.array([float(x) for x in rest.split()])
        except ValueError:
            if key.strip() != "calib_time":
                raise DataFormatError(p, f"field {key.strip()!r}: not a list of numbers", line=i) from None
    return KittiCalibration(vals, p)


def read_timestamps(path: str | Path) -> FloatArray:
    """Seconds since the first stamp of a KITTI ``timestamps.txt`` (``YYYY-MM-DD HH:MM:SS.fffffffff``)."""
    p = Path(path)
    if not p.is_file():
        raise DataNotFoundError(f"KITTI time stamps {p} do not exist")
    out = []
    for i, line in enumerate(p.read_text(encoding="utf-8").splitlines(), start=1):
        text = line.strip()
        if not text:
            continue
        try:
            date, _, frac = text.partition(".")
            t = datetime.strptime(date, "%Y-%m-%d %H:%M:%S").timestamp() + (
                float("0." + frac) if frac else 0.0
            )
        except ValueError:
            raise DataFormatError(p, f"not a time stamp: {text!r}", line=i) from None
        out.append(t)
    if not out:
        raise DataFormatError(p, "no time stamps")
    a = np.array(out)
    return a - a[0]


@dataclass(frozen=True)
class KittiDrive:
    """A KITTI raw drive: file lists, time stamps, OXTS records ``(N, 30)`` and the calibration."""

    path: Path
    left: tuple[Path, ...]
    right: tuple[Path, ...]
    t_s: FloatArray
    oxts: FloatArray
    calibration: KittiCalibration
    _maps: dict[str, tuple[NDArray[np.float32], NDArray[np.float32]]] = field(
        default_factory=dict, repr=False
    )

    def __len__(self) -> int:
        return len(self.left)

    @property
    def camera(self) -> StereoCamera:
        return self.calibration.stereo_camera()

    def pair(self, i: int) -> tuple[NDArray[np.uint8], NDArray[np.uint8]]:
        """Rectified grey left and right images of frame ``i``."""
        out = []
        for cam, files in (("00", self.left), ("01", self.right)):
            img = cv2.imread(str(files[i]), cv2.IMREAD_GRAYSCALE)
            if img is None:
                raise DataFormatError(files[i], "cannot decode image")
            size = (img.shape[1], img.shape[0])
            if size == self.calibration.rect_size:
                out.append(img)
                continue
            if size != self.calibration.raw_size:
                raise DataFormatError(
                    files[i],
                    f"image is {size[0]}x{size[1]}, neither S_rect_00 "
                    f"{self.calibration.rect_size} nor S_00 {self.calibration.raw_size}",
                )
            if cam not in self._maps:
                self._maps[cam] = self.calibration.rectify_maps(cam)
            mx, my = self._maps[cam]
            out.append(cv2.remap(img, mx, my, cv2.INTER_LINEAR))
        return out[0], out[1]


def _images(folder: Path) -> list[Path]:
    if not folder.is_dir():
        raise DataNotFoundError(f"{folder} does not exist (KITTI raw layout: image_00/data/*.png)")
    files = sorted(p for p in folder.iterdir() if p.suffix.lower() == ".png")
    if not files:
        raise DataNotFoundError(f"no PNG images in {folder}")
    return files


def read_kitti_drive(path: str | Path) -> KittiDrive:
    """Read a drive folder (see the module docstring); every frame needs a left, a right and an OXTS file."""
    d = Path(path)
    left = _images(d / "image_00" / "data")
    right = _images(d / "image_01" / "data")
    if [p.name for p in left] != [p.name for p in right]:
        raise DataFormatError(d / "image_01" / "data", "image_00 and image_01 hold different frames")
    calib_path = d / "calib_cam_to_cam.txt"
    if not calib_path.is_file():
        calib_path = d.parent / "calib_cam_to_cam.txt"
    calib = read_calib_cam_to_cam(calib_path)
    oxts_dir = d / "oxts" / "data"
    rows = []
    for p in left:
        f = oxts_dir / (p.stem + ".txt")
        if not f.is_file():
            raise DataNotFoundError(f"{f} is missing (one OXTS record per image)")
        try:
            v = np.array([float(x) for x in f.read_text(encoding="utf-8").split()])
        except ValueError:
            raise DataFormatError(f, "not a list of numbers") from None
        if v.size != OXTS_FIELDS:
            raise DataFormatError(
                f, f"{v.size} numbers, expected {OXTS_FIELDS} (lat lon alt roll pitch yaw ...)"
            )
        rows.append(v)
    ts_path = d / "image_00" / "timestamps.txt"
    t = read_timestamps(ts_path) if ts_path.is_file() else read_timestamps(d / "oxts" / "timestamps.txt")
    if t.size < len(left):
        raise DataFormatError(ts_path, f"{t.size} time stamps for {len(left)} images")
    t = t[: len(left)]
    if np.any(np.diff(t) <= 0):
        raise DataFormatError(ts_path, "time stamps must increase")
    return KittiDrive(d, tuple(left), tuple(right), t, np.array(rows), calib)
