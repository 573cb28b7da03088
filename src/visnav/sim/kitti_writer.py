"""Write a simulated city drive in the KITTI raw layout (see :mod:`visnav.datasets.kitti`).

So that a user holding a real drive runs ``visnav localize --kitti DIR --map MAP`` unchanged, the city
simulator writes the same files: grey ``image_00``/``image_01`` PNGs (rectified, the ``_sync`` release,
or distorted through a radial lens model at a different size, like ``_extract``, which the reader must
rectify), ``timestamps.txt``, ``oxts/data/*.txt`` (lat/lon from the map's projection, roll/pitch of a
gently undulating road that the rendered cameras share, yaw, forward speed, yaw rate) and
``calib_cam_to_cam.txt``.
"""

from __future__ import annotations

from datetime import datetime, timedelta
from pathlib import Path

import cv2
import numpy as np
from numpy.typing import NDArray

from visnav.errors import ConfigError
from visnav.io import atomic_write_bytes, atomic_write_text
from visnav.maps.rough_map import RoughMap
from visnav.sim.campus import CampusRig
from visnav.sim.city import CityWorld, render_city_stereo
from visnav.trajectory import Trajectory

FloatArray = NDArray[np.float64]

__all__ = ["road_tilt", "write_kitti_drive"]

RAW_DISTORTION = np.array([-0.12, 0.03, 0.0, 0.0, 0.0])


def road_tilt(s_m: FloatArray) -> tuple[FloatArray, FloatArray]:
    """OXTS ``(roll, pitch)`` [rad] along the distance driven: +-0.6 deg and +-1.0 deg undulations."""
    s = np.asarray(s_m, dtype=float)
    return np.deg2rad(0.6) * np.sin(s / 37.0), np.deg2rad(1.0) * np.sin(s / 53.0 + 0.4)


def _inverse_projection(rough: RoughMap):  # noqa: ANN202
    from pyproj import Transformer

    if not rough.projection:
        raise ConfigError("the map has no projection (import it with `visnav map import`)")
    tr = Transformer.from_crs(rough.projection, "EPSG:4326", always_xy=True)
    return lambda xy: np.column_stack(tr.transform(xy[:, 0], xy[:, 1]))


def _calib_text(rig: CampusRig, unrectified: bool) -> tuple[str, tuple[int, int]]:
    cam = rig.camera
    f, cx, cy = cam.focal_px, cam.cx_px, cam.cy_px
    W, H = rig.width_px, rig.height_px
    raw = (W + 20, H + 10) if unrectified else (W, H)
    D = RAW_DISTORTION if unrectified else np.zeros(5)
    K = np.array([[f, 0, cx + 10 * unrectified], [0, f, cy + 5 * unrectified], [0, 0, 1]])

    def row(name: str, a: FloatArray) -> str:
        return f"{name}: " + " ".join(f"{v:.6e}" for v in np.ravel(a))

    lines = ["calib_time: 09-Jan-2012 13:57:47", "corner_dist: 9.950000e-02"]
    for k, tx in (("00", 0.0), ("01", -f * rig.baseline_m)):
        P = np.array([[f, 0, cx, tx], [0, f, cy, 0], [0, 0, 1, 0]])
        lines += [
            row(f"S_{k}", raw),
            row(f"K_{k}", K),
            row(f"D_{k}", D),
            row(f"R_{k}", np.eye(3)),
            row(f"T_{k}", [-rig.baseline_m * (k == "01"), 0, 0]),
            row(f"S_rect_{k}", [W, H]),
            row(f"R_rect_{k}", np.eye(3)),
            row(f"P_rect_{k}", P),
        ]
    return "\n".join(lines) + "\n", raw


def _distort(img: NDArray[np.uint8], rig: CampusRig, raw: tuple[int, int]) -> NDArray[np.uint8]:
    """The raw (distorted, larger) image whose rectification is ``img``."""
    cam = rig.camera
    K = np.array([[cam.focal_px, 0, cam.cx_px + 10], [0, cam.focal_px, cam.cy_px + 5], [0, 0, 1]])
    P = np.array([[cam.focal_px, 0, cam.cx_px], [0, cam.focal_px, cam.cy_px], [0, 0, 1]])
    u, v = np.meshgrid(np.arange(raw[0], dtype=np.float32), np.arange(raw[1], dtype=np.float32))
    pts = np.stack([u.ravel(), v.ravel()], axis=-1)[:, None, :]
    rect = cv2.undistortPoints(pts, K, RAW_DISTORTION, P=P).reshape(raw[1], raw[0], 2)
    return cv2.remap(
        img,
        rect[..., 0].astype(np.float32),
        rect[..., 1].astype(np.float32),
        cv2.INTER_LINEAR,
        borderMode=cv2.BORDER_REPLICATE,
    )


def write_kitti_drive(
    folder: Path,
    world: CityWorld,
    rough: RoughMap,
    ground_truth: Trajectory,
    steps: NDArray[np.int64],
    rig: CampusRig,
    rng: np.random.Generator,
    *,
    unrectified: bool = False,
    start: datetime = datetime(2011, 9, 26, 13, 2, 25),
) -> Path:
    """Render the frames ``steps`` of ``ground_truth`` into ``folder`` in the KITTI raw layout."""
    to_lonlat = _inverse_projection(rough)
    folder = Path(folder)
    for sub in ("image_00/data", "image_01/data", "oxts/data"):
        (folder / sub).mkdir(parents=True, exist_ok=True)
    text, raw = _calib_text(rig, unrectified)
    atomic_write_text(folder / "calib_cam_to_cam.txt", text)
    poses = ground_truth.poses
    s_all = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(poses[:, :2], axis=0).T))])
    roll, pitch = road_tilt(s_all)
    lonlat = to_lonlat(poses[:, :2])
    t = ground_truth.t_s
    v = np.gradient(s_all, t)
    w = np.gradient(np.unwrap(poses[:, 2]), t)
    stamps = []
    for k, n in enumerate(steps):
        n = int(n)
        # camera tilt: pitch up = front up = -OXTS pitch; roll = OXTS roll (left side up)
        left, right = render_city_stereo(
            world, poses[n], rig, rng, pitch_rad=-float(pitch[n]), roll_rad=float(roll[n])
        )
        for cam, img in (("00", left), ("01", right)):
            out = _distort(img, rig, raw) if unrectified else img
            ok, buf = cv2.imencode(".png", out)
            if not ok:
                raise RuntimeError("PNG encoding failed")
            atomic_write_bytes(folder / f"image_{cam}" / "data" / f"{k:010d}.png", buf.tobytes())
        yaw = float(poses[n, 2])
        rec = np.zeros(30)
        rec[:6] = [lonlat[n, 1], lonlat[n, 0], 115.0, roll[n], pitch[n], yaw]
        rec[6], rec[7] = v[n] * np.sin(yaw), v[n] * np.cos(yaw)  # vn, ve
        rec[8] = v[n]  # vf
        rec[22] = w[n]  # wu
        rec[23:30] = [0.05, 0.02, 4, 10, 5, 5, 6]
        atomic_write_text(
            folder / "oxts" / "data" / f"{k:010d}.txt", " ".join(f"{x:.12g}" for x in rec) + "\n"
        )
        stamps.append((start + timedelta(seconds=float(t[n]))).strftime("%Y-%m-%d %H:%M:%S.%f") + "000")
    for sub in ("image_00", "image_01", "oxts"):
        atomic_write_text(folder / sub / "timestamps.txt", "\n".join(stamps) + "\n")
    return folder
