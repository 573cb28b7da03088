"""Camera images of the simulated building: the pinhole view of walls and button panels, and the
omnidirectional panorama with the guiding person and the red-LED teaching device (paper Figs. 5, 6, 9).

Rendering is column-wise ray casting against the floor's 2-D walls (one ray per image column,
vectorised), walls shaded by distance with a fixed texture; buttons are drawn with OpenCV as projected
ellipses / quadrilaterals (bezel + face; a lit face is bright orange), occluded where a wall is closer.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
from numpy.typing import NDArray

from visnav.geometry import ray_segment_intersection, transform_points
from visnav.sim.building import Building, Button
from visnav.vision.robot_cameras import CameraView, LevelCamera, OmniCamera

FloatArray = NDArray[np.float64]

__all__ = [
    "render_camera",
    "render_omni",
    "button_pixel_boxes",
    "PersonState",
    "DisplayState",
    "PointerState",
    "LED_HEIGHT_M",
]

LED_HEIGHT_M = 1.0  # the teaching device is held at 1 m
_LIT_BGR = (40, 170, 255)
_FACE_BGR = (205, 205, 205)
_BEZEL_BGR = (60, 60, 60)


@dataclass(frozen=True)
class PersonState:
    """The guiding person: position [m, world] and whether the LED device is shown."""

    xy: FloatArray
    device_visible: bool = True
    device_xyz: FloatArray | None = None  # where the device is held (world, z up); default: LED_HEIGHT_M


@dataclass(frozen=True)
class DisplayState:
    """The car's floor display as drawn: centre [m, world, z above the floor], the direction it faces
    [rad, world], the digit shown and the digit's height [m]."""

    centre_xyz: FloatArray
    normal_rad: float
    digit: int
    digit_height_m: float


@dataclass(frozen=True)
class PointerState:
    """The person's teaching device held up to point at something: its 3-D position [m, world]."""

    xyz: FloatArray
    radius_m: float = 0.02


_DIGIT_BGR = (70, 235, 60)  # green digits: neither the red LED device nor a lit (orange) button
_PLATE_BGR = (25, 25, 25)


def _wall_texture(h: int, w: int, seed: int) -> FloatArray:
    rng = np.random.default_rng(seed)
    base = cv2.GaussianBlur(rng.standard_normal((h, w)).astype(np.float32), (0, 0), 3.0)
    return np.asarray(base, dtype=float) * 6.0


def _world_button(building: Building, b: Button) -> tuple[FloatArray, float]:
    xy = building.to_world(b.centre_E[None, :2])[0]
    return np.array([xy[0], xy[1], b.centre_E[2]]), float(b.normal_rad + building.T_world_E[2])


def _button_corners_world(building: Building, b: Button) -> FloatArray:
    """Four corners (4, 3) of the button's square outline, world frame."""
    c, normal = _world_button(building, b)
    right = np.array([np.sin(normal), -np.cos(normal), 0.0])
    up = np.array([0.0, 0.0, 1.0])
    h = b.size_m / 2
    return np.array(
        [c - h * right + h * up, c + h * right + h * up, c + h * right - h * up, c - h * right - h * up]
    )


def visible_buttons(building: Building, floor: int, car_here: bool, car_floor: int) -> list[Button]:
    out = list(building.hall_buttons(floor))
    if car_here and car_floor == floor:
        out += building.car_buttons()
    return out


def button_pixel_boxes(
    view: CameraView, building: Building, buttons: list[Button], T_world_robot: FloatArray, walls: FloatArray
) -> tuple[list[Button], FloatArray]:
    """Buttons in the image (facing the camera, in front, not occluded) and their pixel boxes (N, 4)."""
    from visnav.geometry import inverse

    T_robot_world = inverse(T_world_robot)
    cam_world = transform_points(T_world_robot, np.zeros((1, 2)))[0]
    keep, boxes = [], []
    for b in buttons:
        c, normal = _world_button(building, b)
        to_cam = cam_world - c[:2]
        if np.dot(to_cam, [np.cos(normal), np.sin(normal)]) <= 0.05:
            continue
        corners = _button_corners_world(building, b)
        pr = np.column_stack([transform_points(T_robot_world, corners[:, :2]), corners[:, 2]])
        u, v, depth = view.project(pr)
        if np.any(depth < 0.15):
            continue
        rng_to = float(np.hypot(*to_cam))
        bearing = np.arctan2(*(transform_points(T_robot_world, c[None, :2])[0][::-1]))
        wall_r = float(ray_segment_intersection(cam_world, bearing + T_world_robot[2], walls)[0])
        if wall_r < rng_to - 0.05:
            continue
        box = np.array([u.min(), v.min(), u.max(), v.max()])
        if (
            box[2] < 0
            or box[3] < 0
            or box[0] > view.camera.width_px - 1
            or box[1] > view.camera.height_px - 1
        ):
            continue
        keep.append(b)
        boxes.append(box)
    return keep, np.asarray(boxes, dtype=float).reshape(-1, 4)


def render_camera(
    building: Building,
    walls: FloatArray,
    buttons: list[Button],
    lit: set[str],
    T_world_robot: FloatArray,
    yaw_rad: float,
    camera: LevelCamera,
    *,
    rng: np.random.Generator | None = None,
    display: DisplayState | None = None,
    pointer: PointerState | None = None,
) -> tuple[CameraView, list[Button], FloatArray]:
    """Render the pinhole view; returns the view, the buttons drawn and their true pixel boxes (N, 4).

    ``display``: the car's floor display (a seven-segment digit) when the car is in view; ``pointer``: the
    red LED of the person's teaching device held up to point at a button (a disc, occluded by walls)."""
    W, H, f = camera.width_px, camera.height_px, camera.f_px
    u = np.arange(W, dtype=float)
    off = np.arctan2(camera.cx - u, f)
    origin = np.asarray(T_world_robot[:2], dtype=float)
    r = ray_segment_intersection(origin, T_world_robot[2] + yaw_rad + off, walls)
    r = np.where(np.isfinite(r), r, 30.0)
    depth = r * np.cos(off)  # (W,)
    v = np.arange(H, dtype=float)[:, None]
    z = camera.height_m + (camera.cy - v) * depth[None, :] / f  # (H, W): height where the ray meets the wall
    shade = building.wall_grey - 6.0 * np.clip(r, 0, 10)[None, :]
    grey = np.where(z < 0.0, 95.0, np.where(z > 2.6, 235.0, shade + _wall_texture(H, W, 7)))
    if rng is not None:
        grey = grey + rng.normal(0.0, 2.0, grey.shape)
    img = np.repeat(np.clip(grey, 0, 255).astype(np.uint8)[..., None], 3, axis=2)
    view = CameraView(image=img, camera=camera, yaw_rad=float(yaw_rad))
    shown, boxes = button_pixel_boxes(view, building, buttons, T_world_robot, walls)
    from visnav.geometry import inverse

    T_robot_world = inverse(T_world_robot)
    for b in shown:
        corners = _button_corners_world(building, b)
        pr = np.column_stack([transform_points(T_robot_world, corners[:, :2]), corners[:, 2]])
        pu, pv, _ = view.project(pr)
        _draw_button(img, b, np.column_stack([pu, pv]), b.name in lit and b.lights)
    if display is not None:
        _draw_display(img, view, display, T_world_robot, walls)
    if pointer is not None:
        _draw_pointer(img, view, pointer, T_world_robot, walls)
    return CameraView(image=img, camera=camera, yaw_rad=float(yaw_rad)), shown, boxes


def _visible_from(
    T_world_robot: FloatArray, xy_world: FloatArray, walls: FloatArray, normal_rad: float | None
) -> bool:
    """The point faces the camera (when ``normal_rad`` is given) and no wall stands in front of it."""
    cam = np.asarray(T_world_robot[:2], dtype=float)
    to_cam = cam - xy_world
    if normal_rad is not None and np.dot(to_cam, [np.cos(normal_rad), np.sin(normal_rad)]) <= 0.05:
        return False
    rng_to = float(np.hypot(*to_cam))
    bearing = float(np.arctan2(-to_cam[1], -to_cam[0]))
    wall_r = float(ray_segment_intersection(cam, bearing, walls)[0])
    return not wall_r < rng_to - 0.03


def _wall_quads(
    centre: FloatArray, normal_rad: float, boxes: list[tuple[float, float, float, float]]
) -> list[FloatArray]:
    """World corners (4, 3) of boxes (x0, y0, x1, y1) [m] drawn on a wall around ``centre``: x to the right
    of a viewer facing the wall, y downwards."""
    right = np.array([-np.sin(normal_rad), np.cos(normal_rad), 0.0])  # the viewer looks along -normal
    up = np.array([0.0, 0.0, 1.0])
    quads = []
    for x0, y0, x1, y1 in boxes:
        pts = [(x0, y0), (x1, y0), (x1, y1), (x0, y1)]
        quads.append(np.array([centre + x * right - y * up for x, y in pts]))
    return quads


def _project_quads(view: CameraView, T_world_robot: FloatArray, quads: list) -> list:
    from visnav.geometry import inverse

    T_robot_world = inverse(T_world_robot)
    out = []
    for q in quads:
        pr = np.column_stack([transform_points(T_robot_world, q[:, :2]), q[:, 2]])
        u, v, depth = view.project(pr)
        if np.any(depth < 0.1):
            return []
        out.append(np.round(np.column_stack([u, v])).astype(np.int32))
    return out


def _draw_display(
    img: NDArray[np.uint8], view: CameraView, d: DisplayState, T_world_robot: FloatArray, walls: FloatArray
) -> None:
    from visnav.vision.floor_display import ASPECT, SEGMENT_BOXES, segments_of

    c = np.asarray(d.centre_xyz, dtype=float)
    if not _visible_from(T_world_robot, c[:2], walls, d.normal_rad):
        return
    hgt = d.digit_height_m
    wid = ASPECT * hgt
    plate = [(-0.8 * wid, -0.7 * hgt, 0.8 * wid, 0.7 * hgt)]
    segs = [
        (x0 * hgt - wid / 2, y0 * hgt - hgt / 2, x1 * hgt - wid / 2, y1 * hgt - hgt / 2)
        for x0, y0, x1, y1 in (SEGMENT_BOXES[s] for s in segments_of(d.digit))
    ]
    quads = _project_quads(view, T_world_robot, _wall_quads(c, d.normal_rad, plate + segs))
    if not quads:
        return
    cv2.fillConvexPoly(img, quads[0], _PLATE_BGR, lineType=cv2.LINE_AA)
    for q in quads[1:]:
        cv2.fillConvexPoly(img, q, _DIGIT_BGR, lineType=cv2.LINE_AA)


def _draw_pointer(
    img: NDArray[np.uint8], view: CameraView, p: PointerState, T_world_robot: FloatArray, walls: FloatArray
) -> None:
    from visnav.geometry import inverse

    xyz = np.asarray(p.xyz, dtype=float)
    if not _visible_from(T_world_robot, xyz[:2], walls, None):
        return
    rel = transform_points(inverse(T_world_robot), xyz[None, :2])[0]
    u, v, depth = view.project(np.array([[rel[0], rel[1], xyz[2]]]))
    if depth[0] < 0.1:
        return
    r = max(int(round(view.camera.f_px * p.radius_m / depth[0])), 1)
    cv2.circle(img, (int(round(u[0])), int(round(v[0]))), r, (30, 30, 240), -1, cv2.LINE_AA)


def _draw_button(img: NDArray[np.uint8], b: Button, quad: FloatArray, lit: bool) -> None:
    centre = quad.mean(axis=0)
    face = _LIT_BGR if lit else _FACE_BGR
    if b.shape == "rect":
        outer = np.round(quad).astype(np.int32)
        inner = np.round(centre + 0.72 * (quad - centre)).astype(np.int32)
        cv2.fillConvexPoly(img, outer, _BEZEL_BGR, lineType=cv2.LINE_AA)
        cv2.fillConvexPoly(img, inner, face, lineType=cv2.LINE_AA)
    else:
        ax_u = 0.5 * float(np.linalg.norm(quad[1] - quad[0]))
        ax_v = 0.5 * float(np.linalg.norm(quad[3] - quad[0]))
        c = (int(round(centre[0])), int(round(centre[1])))
        if ax_u < 1 or ax_v < 1:
            return
        cv2.ellipse(
            img,
            c,
            (max(int(round(ax_u)), 1), max(int(round(ax_v)), 1)),
            0,
            0,
            360,
            _BEZEL_BGR,
            -1,
            cv2.LINE_AA,
        )
        cv2.ellipse(
            img,
            c,
            (max(int(round(0.72 * ax_u)), 1), max(int(round(0.72 * ax_v)), 1)),
            0,
            0,
            360,
            face,
            -1,
            cv2.LINE_AA,
        )


def render_omni(
    walls: FloatArray,
    T_world_robot: FloatArray,
    camera: OmniCamera,
    person: PersonState | None,
    *,
    wall_grey: int = 170,
    rng: np.random.Generator | None = None,
) -> NDArray[np.uint8]:
    """The panorama (H, W, 3) BGR: walls shaded by range, floor, and the person with the red LED device."""
    bearings = camera.bearings()
    elev = camera.elevations()[:, None]
    r = ray_segment_intersection(T_world_robot[:2], T_world_robot[2] + bearings, walls)
    r = np.where(np.isfinite(r), r, 30.0)
    z = camera.height_m + np.tan(elev) * r[None, :]
    grey = np.where(z < 0, 100.0, np.where(z > 2.6, 230.0, wall_grey - 5.0 * np.clip(r, 0, 12)[None, :]))
    if rng is not None:
        grey = grey + rng.normal(0.0, 2.0, grey.shape)
    img = np.repeat(np.clip(grey, 0, 255).astype(np.uint8)[..., None], 3, axis=2)
    if person is None:
        return img
    d = np.asarray(person.xy, dtype=float) - T_world_robot[:2]
    rp = float(np.hypot(*d))
    cols_per_rad = camera.width_px / (2 * np.pi)
    cc = np.arange(camera.width_px)
    rows = np.arange(camera.height_px)[:, None]

    def col_dist(bearing_rad: float) -> NDArray[np.float64]:
        col = camera.column_of(bearing_rad)
        return np.abs((cc - col + camera.width_px / 2) % camera.width_px - camera.width_px / 2)

    def occluded(xy: FloatArray, r: float) -> bool:
        b = float(np.arctan2(xy[1] - T_world_robot[1], xy[0] - T_world_robot[0]))
        return float(ray_segment_intersection(T_world_robot[:2], b, walls)[0]) < r - 0.1

    if rp >= 0.3 and not occluded(person.xy, rp):
        bearing = float(np.arctan2(d[1], d[0]) - T_world_robot[2])
        dcol = col_dist(bearing)
        half_w = max(np.arctan2(0.2, rp) * cols_per_rad, 1.0)
        top = camera.row_of(np.arctan2(1.7 - camera.height_m, rp))
        bottom = camera.row_of(np.arctan2(-camera.height_m, rp))
        body = (dcol[None, :] <= half_w) & (rows >= top) & (rows <= bottom)
        img[body] = (120, 60, 40)  # dark blue clothes (BGR)
    if not person.device_visible:
        return img
    if person.device_xyz is not None:  # held up to point: the device's own bearing, range and height
        dev = np.asarray(person.device_xyz, dtype=float)
        dx = dev[:2] - T_world_robot[:2]
        r_led, z_led = float(np.hypot(*dx)), float(dev[2])
        if r_led < 0.15 or occluded(dev[:2], r_led):
            return img
        dcol = col_dist(float(np.arctan2(dx[1], dx[0]) - T_world_robot[2]))
    else:
        if rp < 0.3 or occluded(person.xy, rp):
            return img
        r_led, z_led = rp, LED_HEIGHT_M
        dcol = col_dist(float(np.arctan2(d[1], d[0]) - T_world_robot[2]))
    led_row = camera.row_of(np.arctan2(z_led - camera.height_m, r_led))
    led_half = max(np.arctan2(0.05, r_led) * cols_per_rad, 0.8)
    led = (dcol[None, :] <= led_half) & (np.abs(rows - led_row) <= max(led_half, 0.8))
    img[led] = (30, 30, 240)
    return img
    bearing = float(np.arctan2(d[1], d[0]) - T_world_robot[2])
    wall_at = float(ray_segment_intersection(T_world_robot[:2], bearing + T_world_robot[2], walls)[0])
    if wall_at < rp - 0.1:
        return img  # occluded
    col = camera.column_of(bearing)
    cols_per_rad = camera.width_px / (2 * np.pi)
    half_w = max(np.arctan2(0.2, rp) * cols_per_rad, 1.0)
    top = camera.row_of(np.arctan2(1.7 - camera.height_m, rp))
    bottom = camera.row_of(np.arctan2(-camera.height_m, rp))
    cc = np.arange(camera.width_px)
    dcol = np.abs((cc - col + camera.width_px / 2) % camera.width_px - camera.width_px / 2)
    rows = np.arange(camera.height_px)[:, None]
    body = (dcol[None, :] <= half_w) & (rows >= top) & (rows <= bottom)
    img[body] = (120, 60, 40)  # dark blue clothes (BGR)
    if person.device_visible:
        if person.device_xyz is not None:  # held up to point: the device's own bearing, range and height
            dx = np.asarray(person.device_xyz[:2], dtype=float) - T_world_robot[:2]
            r_led, z_led = max(float(np.hypot(*dx)), 0.3), float(person.device_xyz[2])
            col = camera.column_of(float(np.arctan2(dx[1], dx[0]) - T_world_robot[2]))
            dcol = np.abs((cc - col + camera.width_px / 2) % camera.width_px - camera.width_px / 2)
        else:
            r_led, z_led = rp, LED_HEIGHT_M
        led_row = camera.row_of(np.arctan2(z_led - camera.height_m, r_led))
        led_half = max(np.arctan2(0.05, r_led) * cols_per_rad, 0.8)
        led = (dcol[None, :] <= led_half) & (np.abs(rows - led_row) <= max(led_half, 0.8))
        img[led] = (30, 30, 240)
    return img
