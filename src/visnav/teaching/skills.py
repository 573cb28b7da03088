"""Sensor-based teaching procedures, motion and verification skills of the take-an-elevator task
(Iwase, Miura, Shirai, "Teaching a mobile robot to take elevators", sections "Route Teaching" and
"Teaching of Vision-Based Operation"; Figs. 3, 5-9).

Everything here works on the robot's own sensor data through :class:`RobotInterface` (scans, images,
odometry, arm feedback); nothing reads the simulator's truth. The procedures implement
:class:`~visnav.teaching.procedures.TeachingProcedure`:

* :class:`RouteByGuiding` (``route``): the user walks ahead with the red-LED device; the robot finds it by
  colour in the omnidirectional image (:class:`~visnav.vision.led_tracker.LedTracker`), gives its position
  to the free-space planner as a temporary destination (:class:`FreeSpacePlanner`) and memorises the trace
  of its own (odometry) poses. Later :class:`TraceFollower` reaches the destination by heading for a point
  ``lookahead_m`` ahead on the trace while the planner keeps the robot in the free space the laser sees, so
  the accumulated odometry error of the trace does not drive it into a wall.
* :class:`ElevatorByPointing` (``elevator_pose``): the user points at the door; the laser scan is searched
  there for the elevator model (:class:`~visnav.maps.elevator_fit.ElevatorModel`).
* :class:`ButtonByPointing` (``button_pose_and_view`` and ``panel_pose_and_view``): the user points at the
  button's rough area; the camera image is searched there for circular / rectangular button shapes
  (:class:`~visnav.vision.buttons.ButtonDetector`), nearest first; each candidate is shown for the user to
  confirm; the confirmed one's position (camera ray + laser range) in the elevator frame and its view
  template are stored.

Verification skills: :func:`button_lit` (the light turns on), :func:`door_open` (laser through the gap),
arrival: :func:`read_floor_display` reads the car's floor display from the camera's pixels (the paper
does not verify the arrival; checking it is a choice of the executor).

Pointing (:func:`perceive_pointing`): the person holds the red-LED device up at the target; the robot
finds it by colour in the omnidirectional image (its bearing), pans the camera there, finds it in the
pinhole image (a viewing ray) and takes the range along the ray from the laser. A click on the camera
image in the console is the same viewing ray (:func:`point_from_ray`).

Object models: the task model's ``objects`` feed the detectors (:func:`elevator_model_from`,
:func:`led_tracker_from`, :func:`button_shapes_from`, :func:`display_model_from`): door width and recess
ranges, button shapes and size range, LED hue range and saturation, the floor display's place and size.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any, Protocol, runtime_checkable

import cv2
import numpy as np
from numpy.typing import ArrayLike, NDArray

from visnav.errors import ConfigError, check_positive
from visnav.geometry import compose, inverse, relative, transform_points, wrap_angle
from visnav.maps.elevator_fit import ElevatorFit, ElevatorModel, FailedElevatorFit, scan_to_points
from visnav.teaching.procedures import (
    BUTTON_POSE_AND_VIEW,
    CONFIRM,
    ELEVATOR_POSE,
    GUIDE,
    NUMBER,
    PANEL_POSE_AND_VIEW,
    POINT_AREA,
    QUANTITY,
    ROUTE,
    Provenance,
    Query,
    Rejection,
    TaughtPiece,
    TeachingContext,
    TeachingRequest,
    TeachResult,
    utc_now,
)
from visnav.vision.buttons import ButtonDetector, extract_template, match_template
from visnav.vision.floor_display import ASPECT, DigitReading, read_digit
from visnav.vision.led_tracker import LedDetection, LedTracker
from visnav.vision.robot_cameras import CameraView, OmniCamera

FloatArray = NDArray[np.float64]

__all__ = [
    "RobotInterface",
    "PushFeedback",
    "FreeSpacePlanner",
    "GuideResult",
    "follow_guide",
    "TraceFollower",
    "FollowResult",
    "go_to_pose",
    "RouteByGuiding",
    "ElevatorByPointing",
    "ButtonByPointing",
    "locate_elevator",
    "elevator_pose_in_map",
    "button_lit",
    "door_open",
    "locate_button",
    "sensing_procedures",
    "ButtonLocation",
    "refine_button",
    "lit_fraction",
    "turn_to",
    "scan_points",
    "grid_waypoint",
    "QuantityByAsking",
    "DisplayModel",
    "FloorReading",
    "PointingPerception",
    "perceive_pointing",
    "point_from_ray",
    "read_floor_display",
    "elevator_model_from",
    "led_tracker_from",
    "button_shapes_from",
    "display_model_from",
]


# ------------------------------------------------------------------------------------------ interface
@dataclass(frozen=True)
class PushFeedback:
    """What the arm reports after a push: the target was within reach; the fingertip met resistance."""

    reached: bool
    contact: bool
    reason: str = ""


@runtime_checkable
class RobotInterface(Protocol):
    """The robot-side handle (``TeachingContext.robot``) the skills use: sensors, motion, arm.

    Poses are in the robot's map (odometry) frame of the current floor, ``[x_m, y_m, theta_rad]``.
    """

    radius_m: float
    omni_camera: OmniCamera
    scan_angles_rad: FloatArray
    arm_shoulder_xyz_m: FloatArray
    arm_reach_m: float

    @property
    def time_s(self) -> float: ...

    @property
    def floor(self) -> int: ...

    def scan(self) -> FloatArray:
        """Ranges (B,) [m] at ``scan_angles_rad`` in the robot frame; ``inf`` = no return."""
        ...

    def omni_image(self) -> NDArray[np.uint8]: ...

    def camera_view(self, yaw_rad: float) -> CameraView: ...

    def pose_estimate(self) -> FloatArray: ...

    def set_pose_estimate(self, pose: ArrayLike) -> None: ...

    def drive(self, v_mps: float, omega_radps: float, dt_s: float) -> bool: ...

    def wait(self, dt_s: float) -> None: ...

    def push(self, target_xyz_robot: ArrayLike) -> PushFeedback: ...

    def prepare_for(
        self, kind: str, params: Mapping[str, Any], knowledge: Mapping[str, TaughtPiece] | None = None
    ) -> None:
        """Eager teaching: the robot gets where ``kind`` is taught (guided by the person, or driving on what
        ``knowledge``, the piece's dependencies, tells it); a no-op where it already is."""
        ...


def scan_points(robot: RobotInterface) -> FloatArray:
    """Current scan as robot-frame points (N, 2)."""
    return scan_to_points(robot.scan_angles_rad, robot.scan())


# ------------------------------------------------------------------------------------ object models
def _pair(value: Any, name: str, default: tuple[float, float]) -> tuple[float, float]:
    if value is None:
        return default
    try:
        lo, hi = (float(v) for v in value)
    except (TypeError, ValueError):
        raise ConfigError(f"object model {name}: expected [low, high], got {value!r}") from None
    return lo, hi


def _geometric(obj: Mapping[str, Any] | None) -> Mapping[str, Any]:
    return dict((obj or {}).get("geometric") or {})


def _photometric(obj: Mapping[str, Any] | None) -> Mapping[str, Any]:
    return dict((obj or {}).get("photometric") or {})


def elevator_model_from(obj: Mapping[str, Any] | None, base: ElevatorModel | None = None) -> ElevatorModel:
    """The laser elevator model with the object model's door width and recess ranges [m]."""
    from dataclasses import replace

    base = base or ElevatorModel()
    g = _geometric(obj)
    return replace(
        base,
        gap_width_range_m=_pair(g.get("door_width_m"), "elevator.door_width_m", base.gap_width_range_m),
        recess_range_m=_pair(g.get("door_recess_m"), "elevator.door_recess_m", base.recess_range_m),
    )


def led_tracker_from(
    obj: Mapping[str, Any] | None, camera: OmniCamera, *, device_height_m: float = 1.0
) -> LedTracker:
    """The LED device tracker with the object model's hue range [deg] and least saturation (0-1)."""
    ph = _photometric(obj)
    hue = ph.get("hue_deg")
    sat = ph.get("min_saturation")
    return LedTracker(
        camera=camera,
        device_height_m=device_height_m,
        hue_range_deg=_pair(hue, "led_device.hue_deg", (0.0, 0.0)) if hue is not None else None,
        min_saturation=int(round(float(sat) * 255)) if sat is not None else 120,
    )


def button_shapes_from(
    obj: Mapping[str, Any] | None,
) -> tuple[tuple[str, ...], tuple[float, float]]:
    """The button shapes to search for and the size range [m] (push surface) from the object model."""
    g = _geometric(obj)
    shapes = tuple(str(x) for x in (g.get("shapes") or ("circle", "rect")))
    bad = [x for x in shapes if x not in ("circle", "rect")]
    if bad:
        raise ConfigError(f"object model shapes: {bad[0]!r} is not 'circle' or 'rect'")
    return shapes, _pair(g.get("size_m"), "size_m", (0.01, 0.2))


@dataclass(frozen=True)
class DisplayModel:
    """The car's floor display as the task model describes it: on the car's front wall beside the door on
    the elevator frame's +y side, ``offset_m`` from the gap's edge, centre ``height_m`` above the floor,
    a digit ``digit_height_m`` high; ``search_m`` of margin around it for the pose error."""

    height_m: float = 1.5
    offset_m: float = 0.075
    digit_height_m: float = 0.09
    search_m: float = 0.12

    def centre_E(self, gap_width_m: float, recess_m: float) -> FloatArray:
        """The display's centre (3,) in the elevator frame."""
        return np.array([recess_m, gap_width_m / 2 + self.offset_m, self.height_m])


def display_model_from(obj: Mapping[str, Any] | None) -> DisplayModel:
    g = _geometric(obj)
    d = DisplayModel()
    return DisplayModel(
        height_m=float(g.get("height_m", d.height_m)),
        offset_m=float(g.get("offset_from_gap_m", d.offset_m)),
        digit_height_m=float(g.get("digit_height_m", d.digit_height_m)),
        search_m=float(g.get("search_m", d.search_m)),
    )


# ------------------------------------------------------------------------------------------ pointing
@dataclass(frozen=True)
class PointingPerception:
    """Where the robot saw the person point: the point (3,) [m, robot frame], the pixel in the view."""

    xyz_robot: FloatArray
    uv_px: tuple[float, float]
    view_yaw_rad: float

    def __bool__(self) -> bool:
        return True


@dataclass(frozen=True)
class NoPointing:
    reason: str

    def __bool__(self) -> bool:
        return False


def point_from_ray(
    robot: RobotInterface, yaw_rad: float, u_px: float, v_px: float, camera: Any
) -> FloatArray | None:
    """The robot-frame point (3,) on the viewing ray through pixel ``(u, v)`` of a view taken with the pan
    unit at ``yaw_rad``, at the laser's range along the ray's bearing; ``None`` without a laser return."""
    view = CameraView(image=np.zeros((1, 1, 3), np.uint8), camera=camera, yaw_rad=float(yaw_rad))
    bearing = float(view.bearing_of(u_px))
    rng = _range_at(robot.scan_angles_rad, robot.scan(), bearing, np.deg2rad(1.0))
    if not np.isfinite(rng):
        return None
    return view.point_from_pixel(float(u_px), float(v_px), rng)


def perceive_pointing(
    robot: RobotInterface, tracker: LedTracker, *, max_wait_s: float = 5.0
) -> PointingPerception | NoPointing:
    """See the person point with the LED device (module docstring), then wait until it is lowered.

    The omni image gives the device's bearing; the camera, panned there, shows it as a red blob: the blob
    nearest the image centre is the device, its pixel a viewing ray; the laser gives the range along it.
    """
    det = tracker.detect(robot.omni_image())
    if not isinstance(det, LedDetection):
        return NoPointing(f"I do not see the LED device: {det.reason}")
    view = robot.camera_view(det.bearing_rad)
    mask = tracker.mask(view.image).astype(np.uint8)
    n, _, stats, centroids = cv2.connectedComponentsWithStats(mask, connectivity=8)
    if n <= 1:
        return NoPointing("the LED device is not in the camera image")
    cx = view.camera.cx
    k = 1 + int(np.argmin(np.abs(centroids[1:, 0] - cx) - 0.01 * stats[1:, cv2.CC_STAT_AREA]))
    u, v = (float(c) for c in centroids[k])
    xyz = point_from_ray(robot, view.yaw_rad, u, v, view.camera)
    if xyz is None:
        return NoPointing("the laser gives no range where the device points")
    t0 = robot.time_s
    while robot.time_s - t0 < max_wait_s and tracker.detect(robot.omni_image()):
        robot.wait(0.5)  # the person lowers the device once the robot has seen it
    return PointingPerception(xyz, (u, v), float(view.yaw_rad))


# ------------------------------------------------------------------------------------ floor display
@dataclass(frozen=True)
class FloorReading:
    """What the camera read on the floor display (``floor`` None: unreadable, with ``reason``)."""

    floor: int | None
    reason: str = ""
    box_px: tuple[float, float, float, float] | None = None


def read_floor_display(
    robot: RobotInterface,
    T_robot_E: ArrayLike,
    gap_width_m: float,
    recess_m: float,
    model: DisplayModel | None = None,
    *,
    min_width_px: float = 8.0,
) -> FloorReading:
    """Pan the camera to where the display should be (elevator frame, from the model) and read its digit
    from the pixels (:func:`visnav.vision.floor_display.read_digit`) inside the projected search box. A
    digit that would be narrower than ``min_width_px`` in the image (seen too obliquely) is not read."""
    m = model or DisplayModel()
    T = np.asarray(T_robot_E, dtype=float).reshape(3)
    c_E = m.centre_E(gap_width_m, recess_m)
    c = np.array([*transform_points(T, c_E[None, :2])[0], c_E[2]])
    view = robot.camera_view(float(np.arctan2(c[1], c[0])))
    half_w = 0.5 * m.digit_height_m + m.search_m
    right = np.array([np.sin(T[2]), -np.cos(T[2])])  # along the front wall, as a viewer in the car sees it
    corners = [
        np.array([*(c[:2] + dx * right), c[2] + dz]) for dx in (-half_w, half_w) for dz in (-half_w, half_w)
    ]
    u, v, depth = view.project(np.asarray(corners))
    if np.any(depth <= 0.1):
        return FloorReading(None, "the display is behind the camera")
    # a whole digit's width / height in this view (the wall is seen obliquely from most places in the car)
    hd = 0.5 * m.digit_height_m
    digit = [np.array([*(c[:2] + dx * ASPECT * right), c[2] + dz]) for dx in (-hd, hd) for dz in (-hd, hd)]
    du, dv, _ = view.project(np.asarray(digit))
    aspect = float(np.ptp(du) / max(np.ptp(dv), 1e-6))
    width_px = aspect * float(np.ptp(dv))
    if width_px < min_width_px:
        return FloorReading(None, f"the display is seen too obliquely to read ({width_px:.0f} px wide)")
    got = read_digit(view.image, (u.min(), v.min(), u.max(), v.max()), expected_aspect=aspect)
    if isinstance(got, DigitReading):
        return FloorReading(int(got.digit), "", got.box_xyxy)
    return FloorReading(None, got.reason)


# -------------------------------------------------------------------------------------------- planner
@dataclass(frozen=True, kw_only=True)
class FreeSpacePlanner:
    """A reactive free-space planner (a vector-field-histogram style heading choice).

    For ``n_headings`` candidate headings the free run of a disc of radius ``radius_m + safety_m`` is the
    distance to the first scan point inside its swept strip; headings outside the laser's view count as
    blocked. Among headings free for ``min(lookahead, distance to target)`` the one nearest the target
    bearing wins (else the freest one); ``omega = k_turn * heading``, ``v = max_speed * cos(heading)`` scaled
    down near obstacles and near the target; headings beyond ``turn_in_place_rad`` turn on the spot.
    """

    radius_m: float = 0.3
    safety_m: float = 0.06
    max_speed_mps: float = 0.45
    max_turn_radps: float = 1.0
    k_turn: float = 1.5
    lookahead_m: float = 1.0
    n_headings: int = 121
    fov_rad: float = float(np.deg2rad(180.0))
    turn_in_place_rad: float = float(np.deg2rad(50.0))

    def __post_init__(self) -> None:
        for name in ("radius_m", "max_speed_mps", "max_turn_radps", "k_turn", "lookahead_m", "fov_rad"):
            check_positive(name, getattr(self, name))
        if self.n_headings < 9:
            raise ConfigError(f"n_headings ({self.n_headings!r}) must be >= 9")

    def free_run(self, points: FloatArray, headings: FloatArray) -> FloatArray:
        """Free distance (H,) [m] along each heading for the inflated disc."""
        d = np.column_stack([np.cos(headings), np.sin(headings)])
        fwd = d @ points.T  # (H, N)
        lat = np.abs(np.column_stack([-d[:, 1], d[:, 0]]) @ points.T)
        r = self.radius_m + self.safety_m
        inside = (lat < r) & (fwd > 0.0)  # points behind or beside do not block moving away from them
        hit = np.where(inside, fwd - np.sqrt(np.clip(r * r - lat * lat, 0, None)), np.inf)
        free = np.clip(hit.min(axis=1), 0.0, None)
        return np.where(np.abs(headings) <= self.fov_rad / 2, free, 0.0)

    def command(self, points: FloatArray, target_xy: ArrayLike) -> tuple[float, float]:
        """Body speeds ``(v_mps, omega_radps)`` towards ``target_xy`` (robot frame) within the free space."""
        t = np.asarray(target_xy, dtype=float).reshape(2)
        dist = float(np.hypot(*t))
        bearing = float(np.arctan2(t[1], t[0]))
        if dist < 1e-3:
            return 0.0, 0.0
        if abs(bearing) > self.turn_in_place_rad:
            return 0.0, float(np.clip(self.k_turn * bearing, -self.max_turn_radps, self.max_turn_radps))
        headings = np.linspace(-self.fov_rad / 2, self.fov_rad / 2, self.n_headings)
        free = self.free_run(points, headings)
        need = min(self.lookahead_m, dist)
        ok = free >= need
        if ok.any():
            h = float(headings[ok][np.argmin(np.abs(headings[ok] - bearing))])
        elif free.max() > 0.05:
            h = float(headings[np.argmax(free - 0.2 * np.abs(headings - bearing))])
        else:
            return 0.0, float(np.sign(bearing or 1.0) * 0.5 * self.max_turn_radps)
        free_h = float(np.interp(h, headings, free))
        omega = float(np.clip(self.k_turn * h, -self.max_turn_radps, self.max_turn_radps))
        if abs(h) > self.turn_in_place_rad:
            return 0.0, omega
        v = self.max_speed_mps * max(np.cos(h), 0.0) * min(1.0, free_h / 0.6) * min(1.0, dist / 0.4)
        return float(min(v, max(free_h - 0.02, 0.0))), omega


# ------------------------------------------------------------------------------------ guiding (LEDs)
@dataclass(frozen=True)
class GuideResult:
    """Outcome of a guided movement; falsy on failure."""

    success: bool
    reason: str
    trace_xy: FloatArray  # (K, 2) robot poses (map frame), decimated
    person_xy: FloatArray  # (M, 2) device positions (map frame)
    duration_s: float
    n_detections: int
    n_frames: int
    # (pose (3,) map frame, scan points (N, 2) robot frame) every ``keyframe_spacing_m`` and at the end
    keyframes: tuple[tuple[FloatArray, FloatArray], ...] = ()

    def __bool__(self) -> bool:
        return self.success


def _keyframe(robot: RobotInterface, max_points: int = 120) -> tuple[FloatArray, FloatArray]:
    pts = scan_points(robot)
    if pts.shape[0] > max_points:
        pts = pts[np.linspace(0, pts.shape[0] - 1, max_points).round().astype(int)]
    return robot.pose_estimate().copy(), pts


def align_scan(
    ref_xy: ArrayLike,
    cur_xy: ArrayLike,
    T_ref_cur0: ArrayLike,
    *,
    gates_m: tuple[float, ...] = (0.6, 0.4, 0.25, 0.15, 0.1, 0.1, 0.08, 0.08),
    inlier_m: float = 0.08,
) -> tuple[FloatArray, float, float] | None:
    """Point-to-point ICP (closed-form 2-D Kabsch/Umeyama step per iteration, nearest neighbours by a
    k-d tree, a shrinking correspondence gate) of scan ``cur_xy`` onto scan ``ref_xy``.

    Returns ``(T_ref_cur, inlier_fraction, rms_m)`` (inliers within ``inlier_m`` at the end), or ``None``
    when too few correspondences are left.
    """
    from scipy.spatial import cKDTree

    ref = np.asarray(ref_xy, dtype=float).reshape(-1, 2)
    cur = np.asarray(cur_xy, dtype=float).reshape(-1, 2)
    if ref.shape[0] < 20 or cur.shape[0] < 20:
        return None
    tree = cKDTree(ref)
    T = np.asarray(T_ref_cur0, dtype=float).reshape(3).copy()
    for gate in gates_m:
        d, j = tree.query(transform_points(T, cur), distance_upper_bound=gate)
        ok = np.isfinite(d)
        if ok.sum() < 20:
            return None
        a, b = cur[ok], ref[j[ok]]
        ca, cb = a.mean(axis=0), b.mean(axis=0)
        u, _, vt = np.linalg.svd((a - ca).T @ (b - cb))
        r = vt.T @ u.T
        if np.linalg.det(r) < 0:
            vt[-1] *= -1
            r = vt.T @ u.T
        t = cb - r @ ca
        T = np.array([t[0], t[1], float(np.arctan2(r[1, 0], r[0, 0]))])
    d, _ = tree.query(transform_points(T, cur))
    inl = d < inlier_m
    rms = float(np.sqrt(np.mean(d[inl] ** 2))) if inl.any() else float("inf")
    return T, float(inl.mean()), rms


def follow_guide(
    robot: RobotInterface,
    tracker: LedTracker,
    planner: FreeSpacePlanner,
    *,
    follow_distance_m: float = 1.0,
    still_time_s: float = 3.0,
    lost_time_s: float = 15.0,
    max_time_s: float = 400.0,
    dt_s: float = 0.2,
    spacing_m: float = 0.2,
    keyframe_spacing_m: float = 1.0,
) -> GuideResult:
    """Follow the LED device until the person stands still near the robot (the destination).

    Every ``keyframe_spacing_m`` of travel and at the destination the scan is kept with the pose estimate
    (a keyframe): a later :class:`TraceFollower` aligns its scans to them to undo its own odometry drift."""
    t0 = robot.time_s
    trace = [robot.pose_estimate()[:2].copy()]
    keyframes = [_keyframe(robot)]
    person: list[FloatArray] = []
    last_seen: FloatArray | None = None
    lost = still = 0.0
    n_det = n_frames = 0
    while robot.time_s - t0 < max_time_s:
        n_frames += 1
        pose = robot.pose_estimate()
        det = tracker.detect(robot.omni_image())
        if isinstance(det, LedDetection) and np.isfinite(det.range_m):
            n_det += 1
            lost = 0.0
            xy_map = transform_points(pose, det.xy_robot()[None, :])[0]
            moved = last_seen is None or float(np.hypot(*(xy_map - last_seen))) > 0.08 * dt_s / 0.2
            still = 0.0 if moved else still + dt_s
            last_seen = xy_map
            person.append(xy_map)
            if still >= still_time_s and det.range_m < follow_distance_m + 0.6:
                keyframes.append(_keyframe(robot))
                return GuideResult(
                    True,
                    "the person stopped: destination reached",
                    _decimate(trace, spacing_m),
                    np.asarray(person),
                    robot.time_s - t0,
                    n_det,
                    n_frames,
                    tuple(keyframes),
                )
        else:
            lost += dt_s
            if lost >= lost_time_s:
                return GuideResult(
                    False,
                    f"lost the LED device for {lost:.0f} s",
                    _decimate(trace, spacing_m),
                    np.asarray(person).reshape(-1, 2),
                    robot.time_s - t0,
                    n_det,
                    n_frames,
                )
        if last_seen is None:
            robot.wait(dt_s)
            continue
        target = transform_points(inverse(pose), last_seen[None, :])[0]
        dist = float(np.hypot(*target))
        if dist > follow_distance_m:
            # a temporary destination on the line to the device, follow_distance_m short of it
            goal = target * (1.0 - follow_distance_m / dist)
            v, w = planner.command(scan_points(robot), goal)
        else:
            v, w = 0.0, float(np.clip(1.2 * np.arctan2(target[1], target[0]), -0.6, 0.6))
        robot.drive(v, w, dt_s)
        trace.append(robot.pose_estimate()[:2].copy())
        if np.hypot(*(trace[-1] - keyframes[-1][0][:2])) >= keyframe_spacing_m:
            keyframes.append(_keyframe(robot))
    return GuideResult(
        False,
        f"guiding took longer than {max_time_s:.0f} s",
        _decimate(trace, spacing_m),
        np.asarray(person).reshape(-1, 2),
        robot.time_s - t0,
        n_det,
        n_frames,
    )


def _decimate(points: list[FloatArray], spacing: float) -> FloatArray:
    p = np.asarray(points, dtype=float).reshape(-1, 2)
    if p.shape[0] < 2:
        return p
    keep = [0]
    for i in range(1, p.shape[0]):
        if np.hypot(*(p[i] - p[keep[-1]])) >= spacing:
            keep.append(i)
    if keep[-1] != p.shape[0] - 1:
        keep.append(p.shape[0] - 1)
    return p[keep]


# ---------------------------------------------------------------------------------- trace following
@dataclass(frozen=True)
class FollowResult:
    success: bool
    reason: str
    duration_s: float
    final_pose: FloatArray
    path_xy: FloatArray = field(repr=False)
    n_anchors: int = 0  # scan alignments to the taught keyframes that corrected the pose estimate

    def __bool__(self) -> bool:
        return self.success


@dataclass(frozen=True, kw_only=True)
class TraceFollower:
    """Reach the end of a memorised trace (route teaching, second phase).

    Parameters
    ----------
    planner : FreeSpacePlanner
    lookahead_m : float, default=1.0
        The temporary destination is this far ahead (along the trace) of the nearest trace point.
    goal_tolerance_m : float, default=0.25
    window : int, default=25
        Trace points searched ahead of the last progress index (the progress never goes back).
    stall_time_s : float, default=25.0
        Give up when the progress index has not advanced for this long.
    keyframe_radius_m : float, default=0.35
        With taught keyframes (scans kept along the trace while guided), the current scan is aligned
        (:func:`align_scan`) to each keyframe once the estimate comes this near it, and to the last one
        before arriving: the pose estimate is re-anchored to the trace, so the drift of this run does not
        add to that of the teaching run.
    """

    planner: FreeSpacePlanner = field(default_factory=FreeSpacePlanner)
    lookahead_m: float = 1.0
    goal_tolerance_m: float = 0.25
    window: int = 25
    stall_time_s: float = 25.0
    max_time_s: float = 600.0
    dt_s: float = 0.2
    keyframe_radius_m: float = 0.35
    min_inliers: float = 0.6
    max_rms_m: float = 0.05

    def _anchor(self, robot: RobotInterface, kf_pose: FloatArray, kf_xy: FloatArray) -> bool:
        """Align the current scan to a keyframe; on a good fit put the estimate where it says."""
        pose = robot.pose_estimate()
        T0 = relative(kf_pose, pose)
        fit = align_scan(kf_xy, scan_points(robot), T0)
        if fit is None:
            return False
        T, inliers, rms = fit
        d = relative(T0, T)
        if inliers < self.min_inliers or rms > self.max_rms_m:
            return False
        if np.hypot(d[0], d[1]) > 1.2 or abs(d[2]) > 0.35:
            return False
        robot.set_pose_estimate(compose(kf_pose, T))
        return True

    def follow(
        self,
        robot: RobotInterface,
        trace_xy: ArrayLike,
        *,
        final_heading_rad: float | None = None,
        keyframes: list[tuple[FloatArray, FloatArray]] | None = None,
    ) -> FollowResult:
        trace = np.asarray(trace_xy, dtype=float).reshape(-1, 2)
        if trace.shape[0] < 1:
            raise ConfigError("trace_xy must hold at least one point")
        kfs = [
            (np.asarray(p, dtype=float).reshape(3), np.asarray(x, dtype=float).reshape(-1, 2))
            for p, x in (keyframes or [])
        ]
        kf_idx = [int(np.argmin(np.linalg.norm(trace - p[:2], axis=1))) for p, _ in kfs]
        cum = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(trace, axis=0), axis=1))])
        t0 = robot.time_s
        idx, last_progress_t = 0, t0
        next_kf, anchors, final_tries = 0, 0, 0
        path = [robot.pose_estimate()[:2].copy()]
        while robot.time_s - t0 < self.max_time_s:
            pose = robot.pose_estimate()
            hi = min(idx + self.window, trace.shape[0])
            near = idx + int(np.argmin(np.linalg.norm(trace[idx:hi] - pose[:2], axis=1)))
            if near > idx:
                idx, last_progress_t = near, robot.time_s
            while next_kf < len(kfs) - 1:  # keyframes along the way (the last one is for arriving)
                kp, kx = kfs[next_kf]
                if np.hypot(*(kp[:2] - pose[:2])) < self.keyframe_radius_m:
                    anchors += self._anchor(robot, kp, kx)
                    pose = robot.pose_estimate()
                elif kf_idx[next_kf] >= idx - 2:
                    break
                next_kf += 1
            to_end = float(np.hypot(*(trace[-1] - pose[:2])))
            if to_end < self.goal_tolerance_m and cum[-1] - cum[idx] < self.lookahead_m + 0.5:
                if kfs and final_tries < 3:  # check the arrival against the destination's keyframe
                    final_tries += 1
                    if self._anchor(robot, *kfs[-1]):
                        anchors += 1
                        pose = robot.pose_estimate()
                        if float(np.hypot(*(trace[-1] - pose[:2]))) >= self.goal_tolerance_m:
                            last_progress_t = robot.time_s
                            continue
                if final_heading_rad is not None:
                    turn_to(robot, final_heading_rad)
                return FollowResult(
                    True,
                    "reached the end of the trace",
                    robot.time_s - t0,
                    robot.pose_estimate(),
                    np.asarray(path),
                    anchors,
                )
            if (
                robot.time_s - last_progress_t > self.stall_time_s
                and cum[-1] - cum[idx] < 1.5
                and to_end < 1.5
            ):
                return FollowResult(
                    True,
                    f"stopped {to_end:.2f} m from the trace's end (blocked: as near as the "
                    "free space allows)",
                    robot.time_s - t0,
                    robot.pose_estimate(),
                    np.asarray(path),
                )
            if robot.time_s - last_progress_t > self.stall_time_s:
                return FollowResult(
                    False,
                    f"no progress along the trace for {self.stall_time_s:.0f} s "
                    f"({cum[-1] - cum[idx]:.1f} m left)",
                    robot.time_s - t0,
                    robot.pose_estimate(),
                    np.asarray(path),
                )
            j = int(np.searchsorted(cum, cum[idx] + self.lookahead_m))
            look = trace[min(j, trace.shape[0] - 1)]
            target = transform_points(inverse(pose), look[None, :])[0]
            pts = scan_points(robot)
            b = float(np.arctan2(target[1], target[0]))
            if self.planner.free_run(pts, np.array([b]))[0] < min(float(np.hypot(*target)), 0.8) - 0.05:
                # the trace runs into an obstacle here (drift): detour through the free space the scan shows
                detour = grid_waypoint(pts, target, self.planner.radius_m + self.planner.safety_m)
                if detour is not None and abs(float(np.arctan2(detour[1], detour[0]))) < np.deg2rad(100.0):
                    target = detour  # (a detour behind the robot leads through unseen space: ignored)
            v, w = self.planner.command(pts, target)
            robot.drive(v, w, self.dt_s)
            path.append(robot.pose_estimate()[:2].copy())
        return FollowResult(
            False,
            f"trace following took longer than {self.max_time_s:.0f} s",
            robot.time_s - t0,
            robot.pose_estimate(),
            np.asarray(path),
        )


def grid_waypoint(
    points: FloatArray,
    target_xy: ArrayLike,
    inflate_m: float,
    *,
    cell_m: float = 0.1,
    half_size_m: float = 4.0,
    ahead_m: float = 0.6,
) -> FloatArray | None:
    """A waypoint ``ahead_m`` along the shortest path to ``target_xy`` through the scan's free space.

    Local occupancy grid (robot frame, ``cell_m`` cells, ``2 half_size_m`` wide) with the scan end points
    as obstacles inflated by ``inflate_m`` (a distance transform); the target is moved to the nearest free
    cell; the path is the minimum-cost route (``skimage.graph.route_through_array``, 8-connected,
    geometric costs). Returns ``None`` when no path exists.
    """
    from scipy.ndimage import distance_transform_edt
    from skimage.graph import route_through_array

    n = int(round(2 * half_size_m / cell_m))
    occ = np.zeros((n, n), dtype=bool)
    ij = np.floor((np.asarray(points, dtype=float) + half_size_m) / cell_m).astype(int)
    ok = (ij >= 0).all(axis=1) & (ij < n).all(axis=1)
    occ[ij[ok, 0], ij[ok, 1]] = True
    free = distance_transform_edt(~occ) * cell_m > inflate_m
    t = np.clip(np.floor((np.asarray(target_xy, dtype=float) + half_size_m) / cell_m).astype(int), 0, n - 1)
    c = n // 2
    free[max(c - 1, 0) : c + 2, max(c - 1, 0) : c + 2] = True  # the robot's own cell
    if not free[t[0], t[1]]:
        fi, fj = np.nonzero(free)
        k = int(np.argmin((fi - t[0]) ** 2 + (fj - t[1]) ** 2))
        t = np.array([fi[k], fj[k]])
    cost = np.where(free, 1.0, 1e6)
    path, total = route_through_array(
        cost, (c, c), (int(t[0]), int(t[1])), fully_connected=True, geometric=True
    )
    if total >= 1e6:
        return None
    xy = (np.asarray(path, dtype=float) + 0.5) * cell_m - half_size_m
    if xy.shape[0] < 2:
        return None
    d = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(xy, axis=0), axis=1))])
    k = int(min(np.searchsorted(d, ahead_m), xy.shape[0] - 1))
    return xy[k]


def turn_to(
    robot: RobotInterface,
    heading_rad: float,
    *,
    tol_rad: float = 0.03,
    max_time_s: float = 20.0,
    dt_s: float = 0.1,
) -> bool:
    """Rotate on the spot to ``heading_rad`` (map frame)."""
    t0 = robot.time_s
    while robot.time_s - t0 < max_time_s:
        err = float(wrap_angle(heading_rad - robot.pose_estimate()[2]))
        if abs(err) < tol_rad:
            return True
        robot.drive(0.0, float(np.clip(1.5 * err, -0.8, 0.8)), dt_s)
    return False


def go_to_pose(
    robot: RobotInterface,
    target_pose_map: ArrayLike,
    planner: FreeSpacePlanner,
    *,
    tol_m: float = 0.04,
    tol_rad: float = 0.03,
    max_time_s: float = 90.0,
    dt_s: float = 0.1,
) -> FollowResult:
    """Guarded movement: drive to a map-frame pose with sensory feedback, within the free space."""
    goal = np.asarray(target_pose_map, dtype=float).reshape(3)
    t0 = robot.time_s
    path = [robot.pose_estimate()[:2].copy()]
    slow = FreeSpacePlanner(
        radius_m=planner.radius_m,
        safety_m=0.0,
        max_speed_mps=min(planner.max_speed_mps, 0.35),
        lookahead_m=0.5,
        fov_rad=planner.fov_rad,
        turn_in_place_rad=planner.turn_in_place_rad,
    )
    while robot.time_s - t0 < max_time_s:
        pose = robot.pose_estimate()
        target = transform_points(inverse(pose), goal[None, :2])[0]
        dist = float(np.hypot(*target))
        if dist < tol_m:
            ok = turn_to(robot, float(goal[2]), tol_rad=tol_rad)
            return FollowResult(
                ok,
                "at the pose" if ok else "could not turn to the heading",
                robot.time_s - t0,
                robot.pose_estimate(),
                np.asarray(path),
            )
        if dist < 0.3:  # fine positioning: turn towards the point, then creep
            b = float(np.arctan2(target[1], target[0]))
            if abs(b) > 0.15 and dist > tol_m:
                robot.drive(0.0, float(np.clip(1.5 * b, -0.6, 0.6)), dt_s)
            else:
                robot.drive(min(0.15, dist / (2 * dt_s) if dt_s > 0 else 0.1), 1.0 * b, dt_s)
        else:
            v, w = slow.command(scan_points(robot), target)
            robot.drive(v, w, dt_s)
        path.append(robot.pose_estimate()[:2].copy())
    return FollowResult(
        False,
        f"did not reach the pose within {max_time_s:.0f} s "
        f"({float(np.hypot(*(goal[:2] - robot.pose_estimate()[:2]))):.2f} m left)",
        robot.time_s - t0,
        robot.pose_estimate(),
        np.asarray(path),
    )


# ------------------------------------------------------------------------------------------ elevator
def elevator_pose_in_map(piece_value: Mapping[str, Any]) -> FloatArray:
    """``T_map_elevator`` (3,) from an ``elevator_pose`` piece value."""
    return np.asarray(piece_value["pose"], dtype=float).reshape(3)


def locate_elevator(
    robot: RobotInterface,
    area_centre_robot: ArrayLike,
    area_radius_m: float,
    model: ElevatorModel | None = None,
) -> ElevatorFit | FailedElevatorFit:
    """Fit the elevator model to the current scan inside the area (robot frame)."""
    return (model or ElevatorModel()).fit(scan_points(robot), area_centre_robot, area_radius_m)


def door_open(
    points_robot: FloatArray,
    T_robot_elevator: ArrayLike,
    gap_width_m: float,
    recess_m: float,
    *,
    beyond_m: float = 0.3,
    min_points: int = 5,
) -> tuple[bool, dict[str, int]]:
    """Verification skill "door open" (laser): the scan sees through the gap.

    In the elevator frame, points inside the gap either lie on the door plane (``x ~ recess_m``: closed),
    or beams cross the door plane inside the gap and end more than ``beyond_m`` past it (into the car
    from the hall, into the hall from the car). Open when at least ``min_points`` beams see through and
    the door-plane points are fewer than 30% of them.
    """
    T = np.asarray(T_robot_elevator, dtype=float)
    pE = transform_points(inverse(T), points_robot)
    r = inverse(T)[:2]  # the robot in the elevator frame
    on_door = (np.abs(pE[:, 1]) < gap_width_m / 2 - 0.08) & (np.abs(pE[:, 0] - recess_m) < 0.06)
    # beams that cross the door plane inside the gap and end beyond_m past it
    dx = pE[:, 0] - r[0]
    safe = np.where(np.abs(dx) > 1e-9, dx, 1e-9)
    y_cross = r[1] + (recess_m - r[0]) / safe * (pE[:, 1] - r[1])
    crosses = (r[0] - recess_m) * (pE[:, 0] - recess_m) < 0
    beyond = crosses & (np.abs(y_cross) < gap_width_m / 2 - 0.05) & (np.abs(pE[:, 0] - recess_m) > beyond_m)
    n_door, n_beyond = int(on_door.sum()), int(beyond.sum())
    return bool(n_beyond >= min_points and n_door < 0.3 * max(n_beyond, 1)), {
        "door_points": n_door,
        "beyond_points": n_beyond,
    }


# ------------------------------------------------------------------------------------------- buttons
def lit_fraction(image: NDArray[np.uint8], box_xyxy: ArrayLike) -> float:
    """Fraction of bright, saturated (lamp-coloured) pixels inside the box."""
    b = np.asarray(box_xyxy, dtype=float).reshape(4)
    x0, y0 = int(max(b[0], 0)), int(max(b[1], 0))
    x1, y1 = int(min(b[2] + 1, image.shape[1])), int(min(b[3] + 1, image.shape[0]))
    if x1 <= x0 or y1 <= y0:
        return 0.0
    hsv = cv2.cvtColor(np.ascontiguousarray(image[y0:y1, x0:x1]), cv2.COLOR_BGR2HSV)
    return float(np.mean((hsv[..., 1] > 100) & (hsv[..., 2] > 150)))


def button_lit(
    before: NDArray[np.uint8] | None,
    after: NDArray[np.uint8],
    box_xyxy: ArrayLike,
    *,
    min_fraction: float = 0.15,
) -> tuple[bool, dict[str, float]]:
    """Verification skill "button pushed": its light turned on (lamp pixels appear in the button box)."""
    f_after = lit_fraction(after, box_xyxy)
    f_before = lit_fraction(before, box_xyxy) if before is not None else 0.0
    return bool(f_after - f_before >= min_fraction or (before is None and f_after >= min_fraction)), {
        "lit_fraction_before": f_before,
        "lit_fraction_after": f_after,
    }


def _range_at(
    robot_scan_angles: FloatArray, ranges: FloatArray, bearing: float, half_width_rad: float
) -> float:
    sel = np.abs(wrap_angle(robot_scan_angles - bearing)) <= half_width_rad
    r = ranges[sel & np.isfinite(ranges)]
    return float(np.median(r)) if r.size else float("nan")


def _wall_normal_at(points: FloatArray, xy: FloatArray, radius: float = 0.25) -> float | None:
    from visnav.geometry import fit_line_tls

    near = points[np.linalg.norm(points - xy, axis=1) < radius]
    if near.shape[0] < 4:
        return None
    line, _ = fit_line_tls(near)
    n = line[:2]
    if n @ (-xy) < 0:  # make it face the robot
        n = -n
    return float(np.arctan2(n[1], n[0]))


@dataclass(frozen=True)
class ButtonLocation:
    """A button seen by the camera and the laser, robot frame."""

    xyz_robot: FloatArray
    normal_rad: float  # robot frame, facing the robot
    size_m: float
    box_px: FloatArray
    view: CameraView
    score: float


def locate_button(
    view: CameraView, box_px: ArrayLike, angles: FloatArray, ranges: FloatArray, score: float = 1.0
) -> ButtonLocation | None:
    """3-D position of a detected button: camera ray through the box centre, range from the laser."""
    b = np.asarray(box_px, dtype=float).reshape(4)
    u, v = 0.5 * (b[0] + b[2]), 0.5 * (b[1] + b[3])
    bearing = float(view.bearing_of(u))
    rng = _range_at(angles, ranges, bearing, np.deg2rad(1.0))
    if not np.isfinite(rng):
        return None
    xyz = view.point_from_pixel(u, v, rng)
    pts = scan_to_points(angles, ranges)
    normal = _wall_normal_at(pts, xyz[:2])
    if normal is None:
        return None
    off = float(np.arctan2(view.camera.cx - u, view.camera.f_px))
    size = float(max(b[2] - b[0], b[3] - b[1]) * rng * np.cos(off) / view.camera.f_px)
    return ButtonLocation(xyz, normal, size, b, view, score)


# ---------------------------------------------------------------------------------------- procedures
def _elevator_piece(request: TeachingRequest, context: TeachingContext) -> TaughtPiece | None:
    if "elevator" in request.dependencies:
        return request.dependencies["elevator"]
    name = request.params.get("elevator")
    if isinstance(name, str) and name in context.knowledge:
        return context.knowledge[name]
    for piece in context.knowledge.values():
        if piece.kind == ELEVATOR_POSE:
            return piece
    return None


@dataclass
class RouteByGuiding:
    """``route``: teaching by guiding (paper "Route Teaching", Figs. 5-6).

    The LED device is found with the hue range and saturation of the task model's ``device`` object model
    (the piece's dependency) when it gives them, else with ``tracker``."""

    tracker: LedTracker
    planner: FreeSpacePlanner = field(default_factory=FreeSpacePlanner)
    follow_distance_m: float = 1.0
    kind: str = ROUTE
    asks_user: bool = True

    def _tracker(self, request: TeachingRequest) -> LedTracker:
        device = request.dependencies.get("device")
        if device is None or not _photometric(device.value):
            return self.tracker
        return led_tracker_from(
            device.value, self.tracker.camera, device_height_m=self.tracker.device_height_m
        )

    def teach(self, request: TeachingRequest, context: TeachingContext) -> TeachResult:
        robot: RobotInterface = context.robot
        robot.prepare_for(self.kind, request.params, {**context.knowledge, **request.dependencies})
        to = request.params.get("to", "the destination")
        prompt = f"Please walk ahead to {to} holding the LED device; I will follow you."
        if request.previous_rejection:
            prompt = f"{request.previous_rejection}. " + prompt
        context.ask(
            Query(
                GUIDE,
                request.name,
                prompt,
                {"to": to, "floor": request.params.get("floor"), "from": request.params.get("from")},
            )
        )
        result = follow_guide(
            robot, self._tracker(request), self.planner, follow_distance_m=self.follow_distance_m
        )
        if not result:
            return Rejection(request.name, result.reason, {"duration_s": result.duration_s})
        frame = str(request.params.get("frame", f"map:{request.params.get('floor', robot.floor)}"))
        trace, person = result.trace_xy, result.person_xy
        kf_poses = [kf[0] for kf in result.keyframes]
        if frame == "elevator":
            elev = _elevator_piece(request, context)
            if elev is None:
                frame = f"map:{robot.floor}"
            else:
                T_E_map = inverse(elevator_pose_in_map(elev.value))
                trace = transform_points(T_E_map, trace)
                person = transform_points(T_E_map, person) if person.size else person
                kf_poses = [compose(T_E_map, p) for p in kf_poses]
        heading = float(robot.pose_estimate()[2])
        if frame == "elevator" and (elev := _elevator_piece(request, context)) is not None:
            heading = float(wrap_angle(heading - elevator_pose_in_map(elev.value)[2]))
        value = {
            "frame": frame,
            "waypoints_xy_m": np.round(trace, 4).tolist(),
            "person_xy_m": np.round(person, 3).tolist(),
            "final_heading_rad": heading,
            "keyframes": [
                {"pose": np.round(p, 4).tolist(), "scan_xy_m": np.round(kf[1], 3).tolist()}
                for p, kf in zip(kf_poses, result.keyframes, strict=True)
            ],
        }
        evidence = {
            "duration_s": round(result.duration_s, 2),
            "n_frames": result.n_frames,
            "n_detections": result.n_detections,
            "length_m": _length(trace),
        }
        conf = result.n_detections / max(result.n_frames, 1)
        return TaughtPiece(
            request.name,
            self.kind,
            value,
            Provenance(utc_now(), "guiding+led_tracking", evidence, round(float(conf), 3)),
        )


def _length(xy: FloatArray) -> float:
    return float(np.sum(np.linalg.norm(np.diff(xy, axis=0), axis=1))) if xy.shape[0] > 1 else 0.0


def _area_in_robot(
    answer: Any,
    robot: RobotInterface,
    T_map_E: FloatArray | None,
    *,
    tracker: LedTracker | None = None,
    on_pointed: Any = None,
) -> tuple[FloatArray, float, float | None]:
    """The pointed area's centre (x, y) in the robot frame, its radius, and the height of the pointed point
    when it is known (a viewing ray or a gesture; ``None`` otherwise).

    ``answer`` gives a point in a frame, a clicked pixel (a viewing ray), or a gesture the robot perceives
    with ``tracker`` (:func:`perceive_pointing`); ``on_pointed(xyz_robot)`` is told what was perceived.
    Raises :class:`ConfigError` with the reason when no point results.
    """
    radius = float(answer.radius_m if answer.radius_m else 0.5)
    if getattr(answer, "gesture", False):
        if tracker is None:
            raise ConfigError("this robot cannot see a pointing gesture")
        seen = perceive_pointing(robot, tracker)
        if not isinstance(seen, PointingPerception):
            raise ConfigError(seen.reason)
        if on_pointed is not None:
            on_pointed(seen.xyz_robot)
        return seen.xyz_robot[:2].copy(), radius, float(seen.xyz_robot[2])
    if getattr(answer, "pixel_uv", None) is not None:
        yaw = float(answer.view_yaw_rad if answer.view_yaw_rad is not None else 0.0)
        camera = robot.camera_view(yaw).camera
        u, v = (float(c) for c in answer.pixel_uv)
        if not (0 <= u < camera.width_px and 0 <= v < camera.height_px):
            raise ConfigError(
                f"the click ({u:.0f}, {v:.0f}) is outside the {camera.width_px}x{camera.height_px} image"
            )
        xyz = point_from_ray(robot, yaw, u, v, camera)
        if xyz is None:
            raise ConfigError("the laser sees nothing along the clicked ray")
        if on_pointed is not None:
            on_pointed(xyz)
        return xyz[:2].copy(), radius, float(xyz[2])
    if answer.point_xy_m is None:
        raise ConfigError("the answer names no point")
    p = np.asarray(answer.point_xy_m, dtype=float).reshape(2)
    if not np.all(np.isfinite(p)):
        raise ConfigError("the pointed point is not finite")
    frame = answer.frame
    if frame == "robot":
        rel = p
    elif frame in ("elevator", "car"):
        if T_map_E is None:
            raise ConfigError("a point in the elevator frame needs the elevator's pose")
        rel = transform_points(inverse(robot.pose_estimate()), transform_points(T_map_E, p[None, :]))[0]
    else:
        rel = transform_points(inverse(robot.pose_estimate()), p[None, :])[0]
    return rel, radius, None


def _ask_pointed_area(
    procedure: Any,
    request: TeachingRequest,
    context: TeachingContext,
    prompt: str,
    payload: Mapping[str, Any],
    T_map_E: FloatArray | None,
) -> tuple[Any, FloatArray, float, float | None]:
    """Ask where something is and turn the answer into an area (:func:`_area_in_robot`), with the
    procedure's gesture tracker and pointing observer. Raises :class:`ConfigError` with the reason."""
    robot: RobotInterface = context.robot
    answer = context.ask(Query(POINT_AREA, request.name, prompt, dict(payload)))
    centre, radius, z = _area_in_robot(
        answer,
        robot,
        T_map_E,
        tracker=_tracker_for(context, robot, procedure.tracker),
        on_pointed=procedure.on_pointed,
    )
    return answer, centre, radius, z


def _tracker_for(context: TeachingContext, robot: RobotInterface, tracker: LedTracker | None) -> LedTracker:
    if tracker is not None:
        return tracker
    return led_tracker_from(context.object_models.get("led_device"), robot.omni_camera)


@dataclass
class ElevatorByPointing:
    """``elevator_pose``: the user points at the door; the laser scan is searched there (Figs. 7-8)."""

    model: ElevatorModel | None = None  # default: from the task model's elevator object model
    kind: str = ELEVATOR_POSE
    asks_user: bool = True
    tracker: LedTracker | None = None  # sees a pointing gesture (default: from the LED object model)
    on_pointed: Any = None  # Callable[[xyz_robot], None]: told where the robot saw the pointing

    def teach(self, request: TeachingRequest, context: TeachingContext) -> TeachResult:
        robot: RobotInterface = context.robot
        robot.prepare_for(self.kind, request.params, {**context.knowledge, **request.dependencies})
        prompt = "Where is the elevator? Please point at its door."
        if request.previous_rejection:
            prompt = f"I could not find it there ({request.previous_rejection}). " + prompt
        payload = {"frame": "map", "object": "the door"}
        try:
            _, centre, radius, _ = _ask_pointed_area(self, request, context, prompt, payload, None)
        except ConfigError as exc:
            return Rejection(request.name, str(exc))
        model = self.model
        if model is None:
            obj = request.dependencies["model"].value if "model" in request.dependencies else None
            model = elevator_model_from(obj if obj is not None else context.object_models.get("elevator"))
        fit = locate_elevator(robot, centre, radius, model)
        if not isinstance(fit, ElevatorFit):
            return Rejection(request.name, fit.reason, {"n_points": fit.n_points})
        pose = robot.pose_estimate()
        T_map_E = compose(pose, fit.T_robot_elevator)
        context.say(
            f"Found the elevator door: gap {fit.gap_width_m:.2f} m, door {fit.recess_m:.2f} m behind "
            f"the wall (residual {fit.residual_m * 1000:.0f} mm)."
        )
        value = {
            "frame": f"map:{robot.floor}",
            "pose": np.round(T_map_E, 5).tolist(),
            "gap_width_m": round(fit.gap_width_m, 4),
            "recess_m": round(fit.recess_m, 4),
            "residual_m": round(fit.residual_m, 5),
            "scan_xy_robot": np.round(scan_points(robot), 3).tolist(),
            "robot_pose": pose.tolist(),
        }
        conf = float(np.clip(1.0 - fit.residual_m / 0.03, 0.0, 1.0))
        return TaughtPiece(
            request.name,
            self.kind,
            value,
            Provenance(utc_now(), "pointing+laser_fit", fit.evidence(), round(conf, 3)),
        )


@dataclass
class ButtonByPointing:
    """``button_pose_and_view`` / ``panel_pose_and_view``: pointing, image search, user confirmation (Fig. 9).

    The camera pans to the pointed point; the detector searches the image area the pointing sphere
    (``radius``) covers, widened by ``search_scales`` while it holds no pattern; only the shapes of the
    task model's button object model are searched for, and a candidate whose size (from the laser range)
    is outside the model's ``size_m`` range is dropped; candidates are offered nearest to the pointed pixel
    first, at most ``max_candidates``; the first one the user confirms is stored. A "no" that clicks
    another place of the shown image is a correction: the search starts again around that pixel.
    """

    kind: str = BUTTON_POSE_AND_VIEW
    search_scales: tuple[float, ...] = (1.0, 2.0)  # the pointed radius, then a wider window
    # re-anchors the pose estimate before the button's position is put in the elevator frame (inside the
    # car: on its walls); without it a panel button is stored with the odometry error since the car's entry
    relocalize: Any = None  # Callable[[], object] | None
    detector: ButtonDetector = field(
        default_factory=lambda: ButtonDetector(
            min_size_frac=0.04, max_size_frac=0.5, min_score=0.3, repetition_weight=0.0, work_size_px=320
        )
    )
    max_candidates: int = 4
    max_corrections: int = 2
    standoff_m: float = 0.8  # first drive this far in front of the pointed wall, facing it (0: stay)
    asks_user: bool = True
    tracker: LedTracker | None = None  # sees a pointing gesture (default: from the LED object model)
    on_pointed: Any = None  # Callable[[xyz_robot], None]: told where the robot saw the pointing
    size_margin: float = 0.25  # a candidate's size may be this fraction outside the model's range

    def _face_the_area(self, robot: RobotInterface, centre: FloatArray, T_map_E: FloatArray) -> FloatArray:
        if self.standoff_m <= 0:
            return centre
        moved = _face_pointed_area(robot, centre, self.standoff_m)
        # re-anchor the odometry on the elevator before positions are put in its frame
        pose = robot.pose_estimate()
        prior = compose(inverse(pose), T_map_E)
        fit = locate_elevator(robot, prior[:2], 0.8)
        if isinstance(fit, ElevatorFit):
            robot.set_pose_estimate(compose(T_map_E, inverse(fit.T_robot_elevator)))  # the robot did not move
        return moved

    def _object_model(self, request: TeachingRequest, context: TeachingContext) -> Mapping[str, Any] | None:
        if "model" in request.dependencies:
            return request.dependencies["model"].value
        name = request.params.get("object")
        return context.object_models.get(str(name)) if name else None

    def teach(self, request: TeachingRequest, context: TeachingContext) -> TeachResult:
        robot: RobotInterface = context.robot
        robot.prepare_for(self.kind, request.params, {**context.knowledge, **request.dependencies})
        elev = _elevator_piece(request, context)
        if elev is None:
            return Rejection(request.name, "the elevator's pose is not known yet")
        T_map_E = elevator_pose_in_map(elev.value)
        what = (
            "the call button"
            if self.kind == BUTTON_POSE_AND_VIEW
            else (
                f"the button for floor {request.params.get('label', request.params.get('floor', '?'))} "
                "on the panel"
            )
        )
        prompt = f"Where is {what}? Please point at it."
        if request.previous_rejection:
            prompt = f"{request.previous_rejection}. " + prompt
        payload = {"frame": "elevator", "object": what}
        try:
            answer, centre, radius, pointed_z = _ask_pointed_area(
                self, request, context, prompt, payload, T_map_E
            )
        except ConfigError as exc:
            return Rejection(request.name, str(exc))
        if answer.height_m is not None:
            height = float(answer.height_m)
        elif pointed_z is not None:
            height = pointed_z
        else:
            height = 1.1
        if answer.radius_m is None and pointed_z is not None:
            radius = 0.15  # a seen pointing or a clicked ray is precise to a few centimetres
        centre = self._face_the_area(robot, centre, T_map_E)
        if self.relocalize is not None:
            pose0 = robot.pose_estimate()
            self.relocalize()
            # the robot did not move: the pointed point stays where it is in the (corrected) map frame
            centre = transform_points(relative(robot.pose_estimate(), pose0), centre[None, :])[0]
        shapes, size_range = button_shapes_from(self._object_model(request, context))
        from dataclasses import replace

        detector = replace(self.detector, shapes=shapes)
        yaw = float(np.arctan2(centre[1], centre[0]))
        view = robot.camera_view(yaw)
        u, v, depth = view.project(np.array([[centre[0], centre[1], height]]))
        if depth[0] <= 0.1:
            return Rejection(request.name, "the pointed area is behind the camera")
        target_uv = (float(u[0]), float(v[0]))
        offered_total = 0
        for correction in range(self.max_corrections + 1):
            result = self._search_and_confirm(
                request, context, robot, view, target_uv, float(depth[0]), radius, detector, size_range,
                T_map_E, what,
            )
            if isinstance(result, tuple):  # a correction: the user clicked the right place in the image
                offered_total += result[1]
                target_uv = result[0]
                # the clicked pixel's depth: the laser range along its ray
                xyz = point_from_ray(robot, view.yaw_rad, target_uv[0], target_uv[1], view.camera)
                depth_now = float(view.project(xyz[None, :])[2][0]) if xyz is not None else float(depth[0])
                depth = np.array([max(depth_now, 0.2)])
                radius = min(radius, 0.15)
                context.say(f"I look again where you clicked (correction {correction + 1}).")
                continue
            return result
        return Rejection(request.name, f"no button confirmed after {self.max_corrections} corrections")

    def _search_and_confirm(
        self,
        request: TeachingRequest,
        context: TeachingContext,
        robot: RobotInterface,
        view: CameraView,
        target_uv: tuple[float, float],
        depth_m: float,
        radius: float,
        detector: ButtonDetector,
        size_range: tuple[float, float],
        T_map_E: FloatArray,
        what: str,
    ) -> TeachResult | tuple[tuple[float, float], int]:
        ranges = robot.scan()
        angles = robot.scan_angles_rad
        u0, v0 = target_uv
        # the indicated area first; when it holds no button-shaped pattern, the pointing may have missed by
        # more than the stated radius: widen the window (candidates are still offered nearest first and
        # each one needs the user's confirmation, so a wider search cannot store a wrong button)
        for scale in self.search_scales:
            half = float(view.camera.f_px * radius * scale / depth_m)
            roi = np.array([u0 - half, v0 - half, u0 + half, v0 + half])
            roi = np.clip(roi, 0, [view.camera.width_px, view.camera.height_px] * 2)
            if roi[2] - roi[0] < 12 or roi[3] - roi[1] < 12:
                return Rejection(request.name, "the pointed area is outside the camera image")
            found = detector.detect(view.image, roi)
            if len(found):
                break
        if len(found) == 0:
            return Rejection(
                request.name, "no button-shaped pattern in the indicated area", {"roi_px": roi.tolist()}
            )
        order = np.argsort(np.hypot(found.centres_xy[:, 0] - u0, found.centres_xy[:, 1] - v0))
        pose = robot.pose_estimate()
        T_E_robot = compose(inverse(T_map_E), pose)
        lo, hi = size_range
        offered = 0
        wrong_size = 0
        for k in order[: self.max_candidates]:
            loc = locate_button(view, found.boxes_xyxy[k], angles, ranges, float(found.scores[k]))
            if loc is None:
                continue
            if not lo * (1 - self.size_margin) <= loc.size_m <= hi * (1 + self.size_margin):
                wrong_size += 1
                continue
            offered += 1
            xyz_E = np.concatenate(
                [transform_points(T_E_robot, loc.xyz_robot[None, :2])[0], [loc.xyz_robot[2]]]
            )
            reply = context.ask(
                Query(
                    CONFIRM,
                    request.name,
                    f"Is this {what}?",
                    {
                        "box_px": loc.box_px.tolist(),
                        "xyz_m": xyz_E.tolist(),
                        "frame": "elevator",
                        "shape": found.kinds[k],
                        "image_shape": list(view.image.shape),
                        "view_yaw_rad": float(view.yaw_rad),
                        "size_m": round(loc.size_m, 4),
                    },
                )
            )
            if not reply.yes:
                if reply.pixel_uv is not None:
                    cu, cv_ = (float(c) for c in reply.pixel_uv)
                    if not (0 <= cu < view.camera.width_px and 0 <= cv_ < view.camera.height_px):
                        return Rejection(request.name, "the corrected click is outside the camera image")
                    return (cu, cv_), offered
                continue
            normal_E = float(wrap_angle(loc.normal_rad + T_E_robot[2]))
            template = extract_template(view.image, loc.box_px)
            value = {
                "frame": "elevator",
                "xyz_m": np.round(xyz_E, 4).tolist(),
                "normal_rad": round(normal_E, 4),
                "shape": "rect" if found.kinds[k] == "rect" else "circle",
                "size_m": round(loc.size_m, 4),
                "template": template.tolist(),
                "floor": request.params.get("floor"),
            }
            evidence = {
                "detector_score": round(loc.score, 3),
                "n_candidates": len(found),
                "offered": offered,
                "box_px": np.round(loc.box_px, 1).tolist(),
            }
            return TaughtPiece(
                request.name,
                self.kind,
                value,
                Provenance(
                    utc_now(), "pointing+image_search+confirmation", evidence, round(float(loc.score), 3)
                ),
            )
        if offered == 0:
            if wrong_size:
                return Rejection(
                    request.name,
                    f"{wrong_size} button-shaped pattern(s), none of the model's size "
                    f"({lo * 100:.0f}-{hi * 100:.0f} cm)",
                )
            return Rejection(
                request.name, "button-shaped patterns found but none could be placed with the laser"
            )
        return Rejection(request.name, f"you rejected all {offered} button candidates in the indicated area")


def _face_pointed_area(robot: RobotInterface, centre: FloatArray, standoff_m: float) -> FloatArray:
    """Drive to ``standoff_m`` in front of the pointed wall point, facing the wall (normal from the laser),
    and return the point in the new robot frame. Stays put when the wall is not seen or the move fails."""
    normal = _wall_normal_at(scan_points(robot), centre, 0.4)
    if normal is None:
        return centre
    stand = centre + standoff_m * np.array([np.cos(normal), np.sin(normal)])
    if np.hypot(*stand) < 0.25 and abs(wrap_angle(normal + np.pi)) < 0.3:
        return centre
    pose0 = robot.pose_estimate()
    goal = compose(pose0, np.array([stand[0], stand[1], normal + np.pi]))
    go_to_pose(
        robot,
        goal,
        FreeSpacePlanner(radius_m=robot.radius_m, fov_rad=float(np.deg2rad(270.0))),
        tol_m=0.1,
        tol_rad=0.08,
        max_time_s=40.0,
    )
    return transform_points(relative(robot.pose_estimate(), pose0), centre[None, :])[0]


def refine_button(
    robot: RobotInterface,
    T_robot_button_xyz: FloatArray,
    template: NDArray[np.uint8],
    size_m: float,
    *,
    search_radius_m: float = 0.06,
    min_match: float = 0.15,
    detector: ButtonDetector | None = None,
) -> tuple[ButtonLocation | None, str]:
    """Visual feedback before pushing (paper Fig. 3b): find the button near its expected position.

    The camera pans to the expected point; in a window of ``search_radius_m`` around it the button
    detector proposes shapes; each is checked against the taught view (normalised cross-correlation of
    the template resized to the candidate's box, at least ``min_match``); the candidate nearest to the
    expected point wins. Without any shape candidate, the best template match in the window is used when
    it scores at least ``0.6``.
    """
    p = np.asarray(T_robot_button_xyz, dtype=float).reshape(3)
    view = robot.camera_view(float(np.arctan2(p[1], p[0])))
    ranges = robot.scan()
    u, v, depth = view.project(p[None, :])
    if depth[0] <= 0.1:
        return None, "the button is behind the camera"
    s = view.camera.f_px / depth[0]
    half_box = 0.5 * size_m * s
    r = search_radius_m * s + 1.5 * half_box
    roi = np.array([u[0] - r, v[0] - r, u[0] + r, v[0] + r])
    roi = np.clip(roi, 0, [view.camera.width_px, view.camera.height_px] * 2)
    if roi[2] - roi[0] < 2 * half_box + 4 or roi[3] - roi[1] < 2 * half_box + 4:
        return None, "the button's expected position is outside the camera image"
    det = detector or ButtonDetector(
        min_size_frac=0.05, max_size_frac=0.7, min_score=0.3, repetition_weight=0.0, work_size_px=240
    )
    found = det.detect(view.image, roi)
    tpl = np.asarray(template, dtype=np.uint8)
    best: tuple[float, FloatArray, float] | None = None
    for box in found.boxes_xyxy:
        size_ratio = max(box[2] - box[0], box[3] - box[1]) / max(2 * half_box, 1.0)
        if not 0.5 <= size_ratio <= 2.0:
            continue
        score = _template_score(view.image, tpl, box)
        if score < min_match:
            continue
        dist = float(np.hypot(0.5 * (box[0] + box[2]) - u[0], 0.5 * (box[1] + box[3]) - v[0]))
        if best is None or dist < best[0]:
            best = (dist, box, score)
    if best is None:
        x0, y0, x1, y1 = (int(round(c)) for c in roi)
        exp = np.array(
            [u[0] - half_box - x0, v[0] - half_box - y0, u[0] + half_box - x0, v[0] + half_box - y0]
        )
        score, box = match_template(view.image[y0:y1, x0:x1], tpl, exp)
        if score < 0.6:
            return None, (
                f"the button's view was not found near the taught position "
                f"({len(found)} shapes, best match {score:.2f})"
            )
        best = (0.0, box + np.array([x0, y0, x0, y0]), score)
    loc = locate_button(view, best[1], robot.scan_angles_rad, ranges, best[2])
    if loc is None:
        return None, "the laser gives no range at the button"
    return loc, ""


def _template_score(image: NDArray[np.uint8], template: NDArray[np.uint8], box: FloatArray) -> float:
    """NCC of the template (taught with a 10% margin) and the candidate box with the same margin."""
    a = extract_template(image, box, size_px=template.shape[0]).astype(float)
    b = template.astype(float)
    a, b = a - a.mean(), b - b.mean()
    den = float(np.sqrt((a * a).sum() * (b * b).sum()))
    return float((a * b).sum() / den) if den > 0 else 0.0


@dataclass
class QuantityByAsking:
    """``quantity``: a number the model asks for (a distance, a time), with its unit and range from the
    piece's params (``unit``, ``min``, ``max``, optional ``prompt``); out of range or not a number is a
    rejection naming the range (the engine re-asks)."""

    kind: str = QUANTITY
    asks_user: bool = True

    def teach(self, request: TeachingRequest, context: TeachingContext) -> TeachResult:
        params = request.params
        unit = str(params.get("unit", ""))
        lo = float(params.get("min", -np.inf))
        hi = float(params.get("max", np.inf))
        prompt = str(params.get("prompt") or f"Please give {request.name.replace('_', ' ')} [{unit}].")
        if request.previous_rejection:
            prompt = f"{request.previous_rejection}. " + prompt
        answer = context.ask(
            Query(NUMBER, request.name, prompt, {"unit": unit, "min": lo, "max": hi})
        )
        value = answer.number
        if value is None or not np.isfinite(float(value)):
            return Rejection(request.name, "the answer is not a number")
        if not lo <= float(value) <= hi:
            return Rejection(request.name, f"{value:g} {unit} is outside {lo:g}-{hi:g} {unit}")
        return TaughtPiece(
            request.name,
            self.kind,
            {"value": float(value), "unit": unit},
            Provenance(utc_now(), "asked", {"min": lo, "max": hi}, 1.0),
        )


def sensing_procedures(
    omni_camera: OmniCamera,
    *,
    radius_m: float = 0.3,
    device_height_m: float = 1.0,
    fov_rad: float = float(np.deg2rad(180.0)),
) -> dict[str, Any]:
    """The sensor-based procedures keyed by kind, ready for a ``ProcedureRegistry`` (and the number asked
    for a ``quantity``)."""
    planner = FreeSpacePlanner(radius_m=radius_m, fov_rad=fov_rad)
    tracker = LedTracker(camera=omni_camera, device_height_m=device_height_m)
    return {
        ROUTE: RouteByGuiding(tracker=tracker, planner=planner),
        ELEVATOR_POSE: ElevatorByPointing(),
        BUTTON_POSE_AND_VIEW: ButtonByPointing(kind=BUTTON_POSE_AND_VIEW),
        PANEL_POSE_AND_VIEW: ButtonByPointing(kind=PANEL_POSE_AND_VIEW, standoff_m=0.0),  # no room in the car
        QUANTITY: QuantityByAsking(),
    }
