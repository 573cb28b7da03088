"""Wiring the simulated building to the robot: the robot handle, the simulated user, the primitive
executor, detection evaluations on randomised buildings, and the figures (paper Figs. 6 and 8).

* :class:`SimRobot` implements :class:`visnav.teaching.skills.RobotInterface` on a
  :class:`~visnav.sim.building_sim.BuildingSim` (sensor readings and commands only).
* :class:`SimulatedUser` implements :class:`visnav.teaching.procedures.User`: it walks the route with the
  LED device, points at the door / buttons by holding the LED device up at them (a gesture the robot's
  cameras see; a configurable placement error; the error of what the robot perceived is measured),
  confirms candidates by looking at them, and, for tests, gives scripted wrong answers first (a plain
  wall for the elevator, a button that does not light).
* :class:`BuildingExecutor` implements :class:`visnav.teaching.procedures.PrimitiveExecutor` for the
  actions of ``take_elevator.yaml``: ``follow_route``, ``localize_elevator``, ``approach``,
  ``push_button``, ``verify_button_lit``, ``wait_door_open``, ``enter_car``, ``exit_car``.
* :func:`evaluate_elevator_detection`, :func:`evaluate_button_detection`: precision / recall on N
  randomised buildings. :func:`plot_route`, :func:`plot_elevator_fit`: the figures.
"""

from __future__ import annotations

import re
from collections.abc import Mapping
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from visnav.errors import ConfigError
from visnav.eval.detection import box_iou, match_detections, precision_recall
from visnav.geometry import compose, inverse, relative, transform_points, wrap_angle
from visnav.maps.elevator_fit import ElevatorFit, ElevatorModel, scan_to_points
from visnav.sim.building import Building, random_building
from visnav.sim.building_sim import BuildingSim
from visnav.sim.odometry import EncoderErrorModel
from visnav.teaching.procedures import (
    BUTTON_POSE_AND_VIEW,
    CONFIRM,
    ELEVATOR_POSE,
    GUIDE,
    PANEL_POSE_AND_VIEW,
    POINT_AREA,
    ROUTE,
    Answer,
    Outcome,
    PrimitiveCall,
    Query,
)
from visnav.teaching.skills import (
    DisplayModel,
    FreeSpacePlanner,
    PushFeedback,
    TraceFollower,
    button_lit,
    display_model_from,
    door_open,
    elevator_model_from,
    elevator_pose_in_map,
    go_to_pose,
    read_floor_display,
    refine_button,
    scan_points,
    sensing_procedures,
    turn_to,
)
from visnav.vision.buttons import ButtonDetector
from visnav.vision.robot_cameras import CameraView

FloatArray = NDArray[np.float64]

__all__ = [
    "SimRobot",
    "SimulatedUser",
    "BuildingExecutor",
    "ElevatorWorld",
    "make_world",
    "default_encoder_errors",
    "evaluate_elevator_detection",
    "evaluate_button_detection",
    "plot_route",
    "plot_elevator_fit",
]


def default_encoder_errors() -> EncoderErrorModel:
    """Odometry errors of the building robot: 0.4% left/right radius mismatch, 2% turn slip, random slip."""
    return EncoderErrorModel(
        left_radius_scale=1.002,
        right_radius_scale=0.998,
        turn_slip_fraction=0.02,
        distance_noise_std_m_per_sqrt_m=0.01,
        yaw_noise_std_rad_per_sqrt_m=0.01,
    )


# ------------------------------------------------------------------------------------------- robot
class SimRobot:
    """The robot-side handle on a :class:`BuildingSim` (:class:`visnav.teaching.skills.RobotInterface`)."""

    def __init__(self, sim: BuildingSim) -> None:
        self.sim = sim
        self.radius_m = float(sim.params.robot_radius_m)
        self.omni_camera = sim.omni
        self.scan_angles_rad = sim.scanner.angles_rad + float(sim.scanner.T_robot_sensor[2])
        self.arm_shoulder_xyz_m = np.asarray(sim.arm.shoulder_xyz_robot, dtype=float)
        self.arm_reach_m = float(sim.arm.reach_m)

    @property
    def time_s(self) -> float:
        return float(self.sim.t_s)

    @property
    def floor(self) -> int:
        return int(self.sim.floor)

    def scan(self) -> FloatArray:
        return self.sim.scan()

    def omni_image(self) -> NDArray[np.uint8]:
        return self.sim.omni_image()

    def camera_view(self, yaw_rad: float) -> CameraView:
        return self.sim.camera_view(yaw_rad)[0]

    def pose_estimate(self) -> FloatArray:
        return self.sim.odom.copy()

    def set_pose_estimate(self, pose: ArrayLike) -> None:
        p = np.asarray(pose, dtype=float).reshape(3).copy()
        p[2] = float(wrap_angle(p[2]))
        self.sim.odom = p

    def drive(self, v_mps: float, omega_radps: float, dt_s: float) -> bool:
        return self.sim.drive(v_mps, omega_radps, dt_s)

    def wait(self, dt_s: float) -> None:
        self.sim.advance(dt_s)
        self.sim._log()

    def push(self, target_xyz_robot: ArrayLike) -> PushFeedback:
        r = self.sim.push(target_xyz_robot)
        return PushFeedback(r.reached, r.contact, r.reason)

    def prepare_for(
        self, kind: str, params: Mapping[str, Any], knowledge: Mapping[str, Any] | None = None
    ) -> None:
        """Eager teaching: get where ``kind`` is taught, driving with the same odometry as everywhere.

        To the elevator hall (the elevator's pose, the call button): the person walks there and the robot
        follows the LED device. Into the car (the panel button): the person calls the car and holds its
        door; the robot drives in on the taught elevator pose. Out at another floor (the route from the
        elevator): the person pushes the floor's button; the robot rides, then drives out in front of the
        door. Back to the start: guided. Nothing happens where the robot already is.
        """
        sim, b = self.sim, self.sim.building
        floor = int(params.get("floor", sim.floor) or sim.floor)
        elevator = _known_elevator(knowledge)
        T_map_E = elevator_pose_in_map(elevator) if elevator is not None else None
        recess = float((elevator or {}).get("recess_m", 0.15))
        if kind in (ELEVATOR_POSE, BUTTON_POSE_AND_VIEW):
            if not self._in_hall(floor):
                self._guided_to(b.floors[sim.floor - 1].hall_point_E())
        elif kind == PANEL_POSE_AND_VIEW and not sim.inside_car():
            if T_map_E is None:
                raise ConfigError("the panel button is taught in the car: the elevator must be known first")
            self._board(T_map_E, recess)
            self._release_door()
        elif kind == ROUTE and params.get("from") == "elevator":
            pE = sim.pose_E()
            if sim.floor == floor and -1.6 < pE[0] < -0.4 and abs(pE[1]) < 0.8:
                return
            if T_map_E is None:
                raise ConfigError("the route from the elevator needs the elevator's pose first")
            if not sim.inside_car():
                self._board(T_map_E, recess)
            if sim.floor != floor:
                self._ride(floor)
            self._drive_E(T_map_E, [np.array([0.3, 0.0, np.pi]), np.array([-0.9, 0.0, np.pi])])
            self._release_door()
        elif kind == ROUTE and params.get("from") == "start":
            start = b.start_pose_world(floor)
            if sim.floor == floor and np.hypot(*(sim.pose[:2] - start[:2])) > 1.0:
                self._guided_to(b.floors[floor - 1].far_end_E())

    # ---- eager teaching: the person helps, the robot drives
    def _in_hall(self, floor: int) -> bool:
        pE = self.sim.pose_E()
        return bool(self.sim.floor == floor and -3.5 < pE[0] < -0.3 and abs(pE[1]) < 2.5)

    def _guided_to(self, target_E: FloatArray) -> None:
        """The person walks from ahead of the robot to ``target_E`` along the floor's walking line; the
        robot follows the LED device (:func:`visnav.teaching.skills.follow_guide`)."""
        from visnav.teaching.skills import follow_guide
        from visnav.vision.led_tracker import LedTracker

        sim, b = self.sim, self.sim.building
        line = b.to_world(_centreline_E(b.floors[sim.floor - 1]))
        target = b.to_world(np.asarray(target_E, dtype=float).reshape(1, 2))[0]
        path = _path_between(line, sim.pose[:2], target)
        sim.start_guide(_ahead_on_path(path, sim.pose[:2], 1.2))
        follow_guide(self, LedTracker(camera=sim.omni), FreeSpacePlanner(radius_m=self.radius_m))
        sim.stop_guide()

    def _drive_E(self, T_map_E: FloatArray, waypoints_E: list[FloatArray]) -> bool:
        planner = FreeSpacePlanner(radius_m=self.radius_m, fov_rad=float(self.sim.scanner.fov_rad))
        for wp in waypoints_E:
            if not go_to_pose(self, compose(T_map_E, wp), planner, tol_m=0.08, max_time_s=40.0):
                return False
        return True

    def _board(self, T_map_E: FloatArray, recess: float) -> None:
        """The person calls the car and holds the door; the robot drives in (elevator frame waypoints, the
        taught door recess; the car's back wall from the laser)."""
        self._call_and_hold()
        here = compose(inverse(T_map_E), self.pose_estimate())
        via = [] if (abs(here[1]) < 0.1 and -1.0 < here[0] < -0.4) else [np.array([-0.8, 0.0, 0.0])]
        pts = transform_points(compose(inverse(T_map_E), self.pose_estimate()), scan_points(self))
        ahead = pts[(np.abs(pts[:, 1]) < 0.3) & (pts[:, 0] > recess + 0.3)]
        back = float(np.median(ahead[:, 0])) if ahead.shape[0] else recess + 1.4
        self._drive_E(T_map_E, [*via, np.array([0.5 * (recess + back), 0.0, 0.0])])

    def _call_and_hold(self) -> None:
        sim = self.sim
        if not sim.door_open():
            sim.car.call(sim.t_s, sim.floor)
            t0 = sim.t_s
            while not sim.door_open() and sim.t_s - t0 < 60.0:
                self.wait(0.5)
        sim.car.close_at = np.inf  # the person holds the door

    def _ride(self, floor: int) -> None:
        sim = self.sim
        sim.car.close_at = sim.t_s + 1.0  # the person lets the door go and pushes the floor's button
        sim.car.press(sim.t_s, floor)
        t0 = sim.t_s
        while (sim.floor != floor or not sim.door_open()) and sim.t_s - t0 < 90.0:
            self.wait(0.5)
        sim.car.close_at = np.inf

    def _release_door(self) -> None:
        sim = self.sim
        if sim.car.close_at == np.inf:
            sim.car.close_at = sim.t_s + 2.0


def _known_elevator(knowledge: Mapping[str, Any] | None) -> Mapping[str, Any] | None:
    """The value of the first elevator-pose piece in ``knowledge`` (role or name -> piece)."""
    for piece in (knowledge or {}).values():
        if getattr(piece, "kind", None) == ELEVATOR_POSE:
            return dict(piece.value)
    return None


def _path_between(line: FloatArray, a: FloatArray, b: FloatArray) -> FloatArray:
    """The part of the polyline ``line`` between the projections of ``a`` and ``b``, oriented from ``a`` to
    ``b``, with ``b`` appended."""
    seg = np.diff(line, axis=0)
    L = np.linalg.norm(seg, axis=1)
    cum = np.concatenate([[0.0], np.cumsum(L)])

    def arc(p: FloatArray) -> float:
        t = np.clip(np.einsum("ij,ij->i", p - line[:-1], seg) / np.maximum(L**2, 1e-9), 0, 1)
        d = np.linalg.norm(line[:-1] + t[:, None] * seg - p, axis=1)
        i = int(np.argmin(d))
        return float(cum[i] + t[i] * L[i])

    sa, sb = arc(a), arc(b)
    inner = line[(cum > min(sa, sb)) & (cum < max(sa, sb))]
    if sa > sb:
        inner = inner[::-1]
    pa = np.array([np.interp(sa, cum, line[:, 0]), np.interp(sa, cum, line[:, 1])])
    return np.vstack([pa, inner, b])


# -------------------------------------------------------------------------------------------- user
_CALL_RE = re.compile(r"call_button_f(\d+)")
_PANEL_RE = re.compile(r"panel_button_f(\d+)")


@dataclass
class SimulatedUser:
    """Answers the robot's queries from the simulator's truth (see the module docstring).

    Parameters
    ----------
    sim : BuildingSim
    rng : numpy.random.Generator
        Draws the pointing errors.
    pointing_error_m : float, default=0.1
        Std of where the person holds the LED device when pointing, along the wall [m] (half of it for a
        button, along the wall and vertically).
    wrong_answers : dict, optional
        ``piece name -> list`` of wrong answers given on the first asks: ``"wall"`` (points at a plain wall),
        ``"dead_button"`` (points at and confirms a button that does not light).
    targets : dict, optional
        ``piece name -> button name``; default from the piece names (``call_button_f1`` -> the up button on
        floor 1, ``panel_button_f2`` -> car button 2).
    """

    sim: BuildingSim
    rng: np.random.Generator
    pointing_error_m: float = 0.1
    wrong_answers: dict[str, list[str]] = field(default_factory=dict)
    targets: dict[str, str] = field(default_factory=dict)
    log: list[str] = field(default_factory=list)
    pointing_errors_m: list[float] = field(default_factory=list)
    _current: dict[str, str] = field(default_factory=dict)
    _pointed: FloatArray | None = None

    def answer(self, query: Query) -> Answer:
        if query.kind == GUIDE:
            return self._guide(query)
        if query.kind == POINT_AREA:
            return self._point(query)
        if query.kind == CONFIRM:
            return self._confirm(query)
        return Answer(kind=query.kind, yes=True)

    # ---- guiding
    def _guide(self, query: Query) -> Answer:
        to = str(query.payload.get("to", ""))
        sim, b = self.sim, self.sim.building
        plan = b.floors[sim.floor - 1]
        line_E = _centreline_E(plan)  # far end -> door
        if to in ("goal", "destination") or query.payload.get("from") == "elevator":
            line_E = line_E[::-1]
        path = b.to_world(line_E)
        start = _ahead_on_path(path, sim.pose[:2], 1.2)
        sim.start_guide(start)
        self.log.append(f"guide {query.piece}: walking {len(start)} waypoints to {to}")
        return Answer(kind=GUIDE, text=f"walking to {to}")

    # ---- pointing
    def _wrong(self, piece: str) -> str | None:
        todo = self.wrong_answers.get(piece)
        if todo:
            return todo.pop(0)
        return None

    def _target_button(self, piece: str) -> str:
        if piece in self.targets:
            return self.targets[piece]
        if m := _CALL_RE.fullmatch(piece):
            f = int(m.group(1))
            names = [bt.name for bt in self.sim.building.hall_buttons(f) if bt.name.startswith("call_up")]
            return names[0] if names else self.sim.building.hall_buttons(f)[0].name
        if m := _PANEL_RE.fullmatch(piece):
            return f"car_{int(m.group(1))}"
        raise ConfigError(f"the simulated user does not know which button {piece!r} is")

    def _point(self, query: Query) -> Answer:
        """The person holds the LED device up at the target (a gesture the robot's cameras see): in front
        of the door's centre, or on the button's face; the hand's placement error is Gaussian along the wall
        (std ``pointing_error_m`` for the door, half of it for a button, also vertically)."""
        sim, b = self.sim, self.sim.building
        wrong = self._wrong(query.piece)
        pe = self.pointing_error_m
        is_door = (
            query.payload.get("frame") == "map"
            or "elevator" in query.prompt.lower()
            and "button" not in query.prompt.lower()
        )
        if is_door:
            recess = b.config.door_recess_m
            target_E = (
                np.array([recess, 0.0, 1.0])
                if wrong != "wall"
                else np.array([0.0, -b.floors[0].hall_half_width_m + 0.6, 1.0])
            )
            normal_E, scale, radius = np.pi, 1.0, 0.6
            self.log.append(f"point {query.piece}: {'a plain wall' if wrong == 'wall' else 'the door'}")
        else:
            name = self._target_button(query.piece)
            if wrong == "dead_button":
                name = self._dead_button(name)
            elif wrong == "wall":
                name = ""
            self._current[query.piece] = name
            if name:
                bt = b.button(name)
                target_E, normal_E = bt.centre_E.copy(), float(bt.normal_rad)
            else:  # a plain stretch of wall
                target_E = np.array([0.0, -b.floors[0].hall_half_width_m + 0.6, 1.1])
                normal_E = np.pi
            scale, radius = 0.5, 0.15
            self.log.append(f"point {query.piece}: {name or 'a plain wall'}")
        n = np.array([np.cos(normal_E), np.sin(normal_E)])
        along = np.array([-n[1], n[0]])
        err = self.rng.normal(0.0, pe * scale, 2)  # along the wall, vertical
        held_E = np.array([*(target_E[:2] + 0.03 * n + err[0] * along), target_E[2] + err[1]])
        stand_E = target_E[:2] + 0.45 * n + 0.3 * along
        target_w = np.array([*b.to_world(target_E[None, :2])[0], target_E[2]])
        held_w = np.array([*b.to_world(held_E[None, :2])[0], held_E[2]])
        sim.point_with_device(held_w, b.to_world(stand_E[None, :])[0])
        self._pointed = target_w
        return Answer(kind=POINT_AREA, gesture=True, radius_m=radius, text="pointing with the LED device")

    def record_pointing(self, xyz_robot: ArrayLike) -> None:
        """The robot's perceived pointed point (robot frame, at the true pose now): its error against the
        target the person meant is kept in ``pointing_errors_m`` (evaluation only)."""
        if getattr(self, "_pointed", None) is None:
            return
        p = np.asarray(xyz_robot, dtype=float).reshape(3)
        world = np.array([*transform_points(self.sim.pose, p[None, :2])[0], p[2]])
        self.pointing_errors_m.append(float(np.linalg.norm(world - self._pointed)))
        self._pointed = None

    def _dead_button(self, name: str) -> str:
        dead = [bt.name for bt in self.sim.building.buttons if not bt.lights]
        return dead[0] if dead else name

    def _confirm(self, query: Query) -> Answer:
        want = self._current.get(query.piece, "")
        box = np.asarray(query.payload.get("box_px", [0, 0, 0, 0]), dtype=float)
        shown = self._shown_button(box)
        yes = bool(want) and shown == want
        self.log.append(
            f"confirm {query.piece}: candidate is {shown or 'no button'} -> {'yes' if yes else 'no'}"
        )
        return Answer(kind=CONFIRM, yes=yes)

    def _shown_button(self, box: FloatArray) -> str:
        """Which true button the candidate box shows (the user looks at the robot's screen)."""
        last = self.sim.last_view
        if last is None:
            return ""
        buttons, boxes = last
        if len(buttons) == 0:
            return ""
        iou = box_iou(box[None, :], boxes)[0]
        k = int(np.argmax(iou))
        return buttons[k].name if iou[k] >= 0.3 else ""


def _centreline_E(plan: Any) -> FloatArray:
    """Walking line of a floor in the elevator frame: corridor far end -> in front of the door."""
    H, c0, wc = plan.hall_half_width_m, plan.corridor_x_m, plan.corridor_width_m
    L1, L2 = plan.corridor_length_m, plan.turn_length_m
    xc = c0 + wc / 2
    if L2 > 0:
        pts = [(c0 - L2 + 0.35, -H - L1 + wc / 2), (xc, -H - L1 + wc / 2), (xc, -H + 0.6)]
    else:
        pts = [(xc, -H - L1 + 0.35), (xc, -H + 0.6)]
    pts += [(-0.7, 0.0)]
    return np.asarray(pts, dtype=float)


def _ahead_on_path(path: FloatArray, xy: FloatArray, ahead_m: float) -> FloatArray:
    """The part of ``path`` from the point ``ahead_m`` beyond the projection of ``xy``."""
    seg = np.diff(path, axis=0)
    L = np.linalg.norm(seg, axis=1)
    cum = np.concatenate([[0.0], np.cumsum(L)])
    best_s, best_d = 0.0, np.inf
    for i in range(seg.shape[0]):
        t = float(np.clip(np.dot(xy - path[i], seg[i]) / max(L[i] ** 2, 1e-9), 0, 1))
        d = float(np.linalg.norm(path[i] + t * seg[i] - xy))
        if d < best_d:
            best_d, best_s = d, cum[i] + t * L[i]
    s0 = min(best_s + ahead_m, cum[-1])
    i = int(np.searchsorted(cum, s0, side="right") - 1)
    i = min(i, seg.shape[0] - 1)
    t = (s0 - cum[i]) / max(L[i], 1e-9)
    first = path[i] + t * seg[i]
    return np.vstack([first, path[i + 1 :]])


# ---------------------------------------------------------------------------------------- executor
class BuildingExecutor:
    """Runs the primitives of ``take_elevator.yaml`` on the simulated robot (see the module docstring)."""

    def __init__(
        self, robot: SimRobot, *, planner: FreeSpacePlanner | None = None, check_arrival: bool = True
    ) -> None:
        self.robot = robot
        self.check_arrival = check_arrival
        self.display_model = DisplayModel()
        self.elevator_model = ElevatorModel()
        # every floor-display reading: time, what was read (None: unreadable), what the display showed
        self.floor_readings: list[dict[str, Any]] = []
        self.sim = robot.sim
        self.planner = planner or FreeSpacePlanner(
            radius_m=robot.radius_m, fov_rad=float(self.sim.scanner.fov_rad)
        )
        self.follower = TraceFollower(planner=self.planner)
        self.T_map_E: FloatArray | None = None
        self.elevator_value: Mapping[str, Any] | None = None
        self._before: dict[str, tuple[NDArray[np.uint8], FloatArray, float]] = {}
        self.log: list[str] = []
        self.runs = 0
        self._car_dims: dict[str, float] = {}  # the car's half width and depth as measured in this run

    @property
    def _E(self) -> FloatArray:
        """``T_map_E``, known once a primitive with the elevator's knowledge has run."""
        if self.T_map_E is None:
            raise ConfigError("the elevator's pose is not known yet")
        return self.T_map_E

    def begin_run(self) -> None:
        self.runs += 1
        self._car_dims = {}  # measured afresh in every run
        self.sim.reset(1)
        self.sim.stop_guide()

    def execute(self, call: PrimitiveCall) -> Outcome:
        t0 = self.robot.time_s
        handler = getattr(self, f"_do_{call.action}", None)
        if handler is None:
            return Outcome(False, f"the simulated robot cannot do {call.action!r}")
        if "elevator" in call.knowledge:
            self.elevator_value = call.knowledge["elevator"].value
            self.T_map_E = elevator_pose_in_map(self.elevator_value)
        for role in ("model", "door"):  # the elevator's object model feeds the laser fits
            piece = call.knowledge.get(role)
            if piece is not None and piece.name == "elevator_model":
                self.elevator_model = elevator_model_from(piece.value)
        if "display" in call.knowledge:
            self.display_model = display_model_from(call.knowledge["display"].value)
        out: Outcome = handler(call)
        self.log.append(f"{self.robot.time_s:8.1f} s {call.action}: {'ok' if out else out.reason}")
        return Outcome(out.success, out.reason, self.robot.time_s - t0, out.evidence, out.blame)

    # ---- frames
    def _to_map(self, frame: str, xy: FloatArray) -> FloatArray:
        if frame == "elevator":
            if self.T_map_E is None:
                raise ConfigError("a pose in the elevator frame before the elevator is known")
            return transform_points(self.T_map_E, xy)
        return xy

    def _pose_to_map(self, value: Mapping[str, Any]) -> FloatArray:
        pose = np.asarray(value["pose"], dtype=float)
        if value.get("frame") == "elevator":
            if self.T_map_E is None:
                raise ConfigError("a pose in the elevator frame before the elevator is known")
            return compose(self.T_map_E, pose)
        return pose

    # ---- actions
    def _do_follow_route(self, call: PrimitiveCall) -> Outcome:
        route = call.knowledge["route"].value
        frame = str(route.get("frame", "map"))
        trace = self._to_map(frame, np.asarray(route["waypoints_xy_m"], dtype=float).reshape(-1, 2))
        heading = route.get("final_heading_rad")
        if heading is not None and frame == "elevator" and self.T_map_E is not None:
            heading = float(heading) + float(self.T_map_E[2])
        keyframes = [
            (
                compose(self.T_map_E, np.asarray(kf["pose"], dtype=float))
                if frame == "elevator" and self.T_map_E is not None
                else np.asarray(kf["pose"], dtype=float),
                np.asarray(kf["scan_xy_m"], dtype=float),
            )
            for kf in route.get("keyframes", [])
        ]
        res = self.follower.follow(self.robot, trace, final_heading_rad=heading, keyframes=keyframes)
        return Outcome(
            res.success, res.reason, evidence={"bumps": self.sim.bumps, "scan_anchors": res.n_anchors}
        )

    def _do_localize_elevator(self, call: PrimitiveCall) -> Outcome:
        if self.T_map_E is None:
            return Outcome(False, "no elevator pose")
        pose = self.robot.pose_estimate()
        to_door = self._E[:2] - pose[:2]
        turn_to(self.robot, float(np.arctan2(to_door[1], to_door[0])))  # look where the door should be
        pose = self.robot.pose_estimate()
        T_robot_E_prior = compose(inverse(pose), self._E)
        fit = self.elevator_model.fit(scan_points(self.robot), T_robot_E_prior[:2], 1.0)
        if not isinstance(fit, ElevatorFit):
            return Outcome(
                False, f"elevator not found where it was taught: {fit.reason}", blame=("elevator",)
            )
        corrected = compose(self._E, inverse(fit.T_robot_elevator))
        shift = float(np.hypot(*(corrected[:2] - pose[:2])))
        self.robot.set_pose_estimate(corrected)
        return Outcome(True, evidence={"correction_m": shift, **fit.evidence()})

    def _inside_estimate(self) -> bool:
        """The robot believes it is inside the car (behind the door plane)."""
        if self.T_map_E is None:
            return False
        here = compose(inverse(self._E), self.robot.pose_estimate())
        return bool(here[0] > float((self.elevator_value or {}).get("recess_m", 0.15)) + 0.1)

    def _car_walls(self) -> dict[str, float] | None:
        """The car's back wall (direction, x) and side walls (y) in the elevator frame from the scan, as the
        robot's pose estimate places them (total-least-squares lines through the wall points)."""
        from visnav.geometry import fit_line_tls

        T_E_r = compose(inverse(self._E), self.robot.pose_estimate())
        pts = transform_points(T_E_r, scan_points(self.robot))
        recess = float((self.elevator_value or {}).get("recess_m", 0.15))
        car = pts[(pts[:, 0] > recess + 0.05) & (pts[:, 0] < recess + 3.0) & (np.abs(pts[:, 1]) < 1.5)]
        if car.shape[0] < 20:
            return None
        back = car[car[:, 0] > car[:, 0].max() - 0.08]
        if back.shape[0] < 8:
            return None
        line, _ = fit_line_tls(back)
        out = {
            "back_angle": float(np.arctan2(line[1], line[0]) % np.pi),
            "back_x": float(np.median(back[:, 0])),
        }
        mid = car[(car[:, 0] > recess + 0.2) & (car[:, 0] < out["back_x"] - 0.2)]
        left, right = mid[mid[:, 1] > T_E_r[1] + 0.2], mid[mid[:, 1] < T_E_r[1] - 0.2]
        if left.shape[0] >= 8:
            sel = left[left[:, 1] > left[:, 1].max() - 0.08]
            if sel.shape[0] >= 8:
                out["left_y"] = float(np.median(sel[:, 1]))
        if right.shape[0] >= 8:
            sel = right[right[:, 1] < right[:, 1].min() + 0.08]
            if sel.shape[0] >= 8:
                out["right_y"] = float(np.median(sel[:, 1]))
        # the car's front wall beside the door (and the closed door) lies in the door plane x = recess
        half_gap = 0.5 * float((self.elevator_value or {}).get("gap_width_m", 1.0))
        # (the side walls, and the hall wall seen through the open door further out, are left out: of what
        # remains near the door plane the innermost line is the car's front wall)
        y_in = min(out.get("left_y", 1.5) - T_E_r[1], T_E_r[1] - out.get("right_y", -1.5)) - 0.06
        front = pts[(np.abs(pts[:, 0] - recess) < 0.35) & (np.abs(pts[:, 1] - T_E_r[1]) < y_in)]
        front = front[np.abs(front[:, 1]) > half_gap + 0.08]
        if front.shape[0] >= 8:
            front = front[front[:, 0] > front[:, 0].max() - 0.06]
            if front.shape[0] >= 8:
                out["front_x"] = float(np.median(front[:, 0]))
        return out

    def _car_heading_error(self, min_agreement: float = 0.6) -> float | None:
        """The heading error from all the car's walls at once: every wall of the car runs along x or y of
        the elevator frame, so the directions of short scan chords (between neighbouring beams) inside
        the car agree modulo 90 degrees; their circular mean of ``4 * angle`` gives the error. Unlike one
        wall's line fit, this holds whichever walls the laser's blind sector hides."""
        T_E_r = compose(inverse(self._E), self.robot.pose_estimate())
        pts = transform_points(T_E_r, scan_points(self.robot))
        if pts.shape[0] < 5:
            return None
        k = 6  # chords over 2k beams: long enough to average the range noise
        if pts.shape[0] < 2 * k + 5:
            return None
        d = pts[2 * k :] - pts[: -2 * k]
        mid = pts[k:-k]
        recess = float((self.elevator_value or {}).get("recess_m", 0.15))
        length = np.hypot(d[:, 0], d[:, 1])
        ok = (length > 0.05) & (length < 0.5) & (mid[:, 0] > recess - 0.05) & (mid[:, 0] < recess + 3.0)
        ok &= np.abs(mid[:, 1]) < 1.5
        if ok.sum() < 20:
            return None
        z = np.exp(4j * np.arctan2(d[ok, 1], d[ok, 0]))
        zm = z.mean()
        if abs(zm) < min_agreement:
            return None
        return float(np.angle(zm) / 4.0)

    def relocalize_in_car_if_known(self) -> bool:
        """Re-anchor on the car's walls when the elevator is known and the robot believes it is inside."""
        return self.T_map_E is not None and self._inside_estimate() and self._relocalize_in_car()

    def _relocalize_in_car(self) -> bool:
        """Correct the pose estimate against the car's walls in a car-fixed frame that is the same in every
        run: heading from all walls (:meth:`_car_heading_error`), x from the front wall (in the door plane
        ``x = recess``), y from the midpoint of the side walls (the car is centred on its door). The car's
        half width and depth are remembered whenever both walls of a pair are seen, so one side wall (or
        the back wall, when the front one is in the laser's blind sector) suffices later; only without
        them does it fall back to the walls measured on entry. An entry-relative reference alone would
        carry that run's entry error into the pose, so a button taught in one run would be looked for in
        the wrong place in the next (the cause of second-run re-teaching)."""
        ref = getattr(self, "_car_ref", None)
        now = self._car_walls()
        if now is None:
            return False
        recess = float((self.elevator_value or {}).get("recess_m", 0.15))
        for _ in range(2):  # the wall selection depends on the heading: refine once more after correcting
            eps = self._car_heading_error()
            if eps is None or abs(eps) > 0.25:
                return False  # the walls are not seen well enough, or implausibly far off
            T_E_r = compose(inverse(self._E), self.robot.pose_estimate())
            T_E_r[2] -= eps
            self.robot.set_pose_estimate(compose(self._E, T_E_r))
            now = self._car_walls()
            if now is None:
                return True
        dims = self._car_dims
        T_E_r = compose(inverse(self._E), self.robot.pose_estimate())
        if "front_x" in now and abs(now["front_x"] - recess) < 0.3:
            T_E_r[0] -= now["front_x"] - recess
            dims["depth"] = now["back_x"] - now["front_x"]
        elif "depth" in dims and abs(now["back_x"] - dims["depth"] - recess) < 0.3:
            T_E_r[0] -= now["back_x"] - dims["depth"] - recess
        elif ref is not None and abs(now["back_x"] - ref["back_x"]) < 0.2:
            T_E_r[0] -= now["back_x"] - ref["back_x"]
        if "left_y" in now and "right_y" in now and abs(now["left_y"] + now["right_y"]) < 0.4:
            T_E_r[1] -= 0.5 * (now["left_y"] + now["right_y"])
            dims["half_width"] = 0.5 * (now["left_y"] - now["right_y"])
        elif "half_width" in dims and ("left_y" in now or "right_y" in now):
            hw = dims["half_width"]
            dy = now["left_y"] - hw if "left_y" in now else now["right_y"] + hw
            if abs(dy) < 0.2:
                T_E_r[1] -= dy
        elif ref is not None:
            dys = [now[k] - ref[k] for k in ("left_y", "right_y") if k in now and k in ref]
            dys = [d for d in dys if abs(d) < 0.2]
            if dys:
                T_E_r[1] -= float(np.mean(dys))
        self.robot.set_pose_estimate(compose(self._E, T_E_r))
        return True

    def _do_approach(self, call: PrimitiveCall) -> Outcome:
        if self._inside_estimate():
            self._relocalize_in_car()
        target = self._pose_to_map(call.knowledge["target"].value)
        res = go_to_pose(self.robot, target, self.planner)
        if not res:
            return Outcome(False, res.reason)
        # guarded movement with sensory feedback: re-anchor on the elevator (or the car's walls), correct
        before = self.robot.pose_estimate()
        found = self._relocalize_in_car() if self._inside_estimate() else self._relocalize() is not None
        shift = float(np.hypot(*(self.robot.pose_estimate()[:2] - before[:2])))
        dth = abs(float(wrap_angle(self.robot.pose_estimate()[2] - before[2])))
        if found and (shift > 0.02 or dth > 0.02):
            res = go_to_pose(self.robot, target, self.planner)
        return Outcome(res.success, res.reason, evidence={"relocalized": bool(found), "correction_m": shift})

    def _button_robot_xyz(self, value: Mapping[str, Any]) -> FloatArray:
        xyz = np.asarray(value["xyz_m"], dtype=float)
        xy_map = self._to_map(str(value.get("frame", "elevator")), xyz[None, :2])
        rel = transform_points(inverse(self.robot.pose_estimate()), xy_map)[0]
        return np.array([rel[0], rel[1], xyz[2]])

    def _do_push_button(self, call: PrimitiveCall) -> Outcome:
        if self._inside_estimate():
            self._relocalize_in_car()
        piece = call.knowledge["button"]
        value = piece.value
        template = np.asarray(value["template"], dtype=np.uint8)
        expected = self._button_robot_xyz(value)
        loc, why = refine_button(self.robot, expected, template, float(value.get("size_m", 0.05)))
        if loc is None:
            return Outcome(False, why, blame=("button",))
        self._before[piece.name] = (loc.view.image.copy(), loc.box_px, loc.view.yaw_rad)
        fb = self.robot.push(loc.xyz_robot)
        if not fb.reached:
            return Outcome(False, f"the arm cannot reach the button: {fb.reason}")
        return Outcome(True, evidence={"match": loc.score})

    def _do_verify_button_lit(self, call: PrimitiveCall) -> Outcome:
        piece = call.knowledge["button"]
        if piece.name not in self._before:
            return Outcome(False, "the button was not pushed", blame=("button",))
        before, box, yaw = self._before.pop(piece.name)
        after = self.robot.camera_view(yaw).image
        lit, ev = button_lit(before, after, box)
        if not lit:
            return Outcome(False, "the pushed button did not light", evidence=ev, blame=("button",))
        return Outcome(True, evidence=ev)

    def _door_state(self) -> tuple[bool, dict[str, int], FloatArray]:
        ev = self.elevator_value or {}
        pts = scan_points(self.robot)
        T_robot_E = compose(inverse(self.robot.pose_estimate()), self._E)
        is_open, info = door_open(
            pts, T_robot_E, float(ev.get("gap_width_m", 1.0)), float(ev.get("recess_m", 0.15))
        )
        return is_open, info, transform_points(inverse(T_robot_E), pts)

    def _do_wait_door_open(self, call: PrimitiveCall, timeout_s: float = 60.0) -> Outcome:
        if self.T_map_E is None:
            return Outcome(False, "no elevator pose")
        floor = int(call.params.get("floor", 0) or 0)
        inside = self._inside_estimate()
        if inside:
            self._relocalize_in_car()
            if floor and self.check_arrival:
                self._to_display_view()
            turn_to(self.robot, float(wrap_angle(self._E[2] + np.pi)))
        t0 = self.robot.time_s
        read: int | None = None
        while self.robot.time_s - t0 < timeout_s:
            is_open, info, pts_E = self._door_state()
            if is_open and inside and floor and self.check_arrival:
                read = self._read_floor()
                if read != floor:
                    self.robot.wait(0.5)  # not (known to be) the floor: stay on
                    continue
            if is_open:
                ev = self.elevator_value or {}
                beyond = pts_E[
                    (np.abs(pts_E[:, 1]) < float(ev.get("gap_width_m", 1.0)) / 2 - 0.1)
                    & (pts_E[:, 0] > float(ev.get("recess_m", 0.15)) + 0.3)
                ]
                if beyond.shape[0]:
                    self._car_back_x = float(np.median(beyond[:, 0]))
                return Outcome(
                    True,
                    evidence={
                        **info,
                        "waited_s": self.robot.time_s - t0,
                        "floor_read": read,
                    },
                )
            self.robot.wait(0.5)
        return Outcome(False, f"the door did not open within {timeout_s:.0f} s")

    def _to_display_view(self) -> None:
        """Back off on the car's axis until the floor display is inside the camera's vertical view (a robot
        that pushed the panel button stands too close to the front wall to see it)."""
        ev = self.elevator_value or {}
        recess = float(ev.get("recess_m", 0.15))
        cam = self.sim.camera
        top = self.display_model.height_m + 0.5 * self.display_model.digit_height_m + 0.05
        tan_half = (cam.height_px / 2) / cam.f_px
        dist = max((top - cam.height_m) / tan_half + 0.1, 0.6)
        here = compose(inverse(self._E), self.robot.pose_estimate())
        if here[0] - recess >= dist and abs(here[1]) < 0.3:
            return
        back = getattr(self, "_car_back_x", recess + 1.4)
        x = min(recess + dist, back - self.robot.radius_m - 0.1)
        target = compose(self._E, np.array([x, 0.0, np.pi]))
        go_to_pose(self.robot, target, self.planner, tol_m=0.08, max_time_s=20.0)
        self._relocalize_in_car()

    def _read_floor(self) -> int | None:
        """Read the car's floor display from the camera; each reading is logged with what the display
        really showed (``floor_readings``, for the evaluation only)."""
        ev = self.elevator_value or {}
        T_robot_E = compose(inverse(self.robot.pose_estimate()), self._E)
        got = read_floor_display(
            self.robot,
            T_robot_E,
            float(ev.get("gap_width_m", 1.0)),
            float(ev.get("recess_m", 0.15)),
            self.display_model,
        )
        self.floor_readings.append(
            {
                "t_s": round(self.robot.time_s, 2),
                "read": got.floor,
                "shown": int(self.sim.car.shown_floor(self.sim.t_s)),
                "reason": got.reason,
                "checked": self.check_arrival,
            }
        )
        return got.floor

    def _via(self, waypoints_E: list[FloatArray], what: str) -> Outcome:
        for target_E in waypoints_E:
            res = go_to_pose(
                self.robot, compose(self._E, target_E), self.planner, tol_m=0.06, max_time_s=40.0
            )
            if not res:
                return Outcome(False, f"could not {what}: {res.reason}")
        return Outcome(True)

    def _do_enter_car(self, call: PrimitiveCall) -> Outcome:
        """Line up on the gap's axis in the hall, then drive to the middle of the car."""
        ev = self.elevator_value or {}
        recess = float(ev.get("recess_m", 0.15))
        back = getattr(self, "_car_back_x", recess + 1.4)
        via = [np.array([0.5 * (recess + back), 0.0, 0.0])]
        here = compose(inverse(self._E), self.robot.pose_estimate())
        if abs(here[1]) > 0.1 or here[0] > -0.4:
            via.insert(0, np.array([-0.6, 0.0, 0.0]))
        out = self._via(via, "get on the elevator")
        if out:
            self._car_ref = self._car_walls()  # the car's walls as seen right after entering
        return out

    def _do_exit_car(self, call: PrimitiveCall) -> Outcome:
        """Line up on the gap's axis inside the car, then drive out to 1 m in front of the door."""
        ev = self.elevator_value or {}
        recess = float(ev.get("recess_m", 0.15))
        inner = recess + self.robot.radius_m + 0.15
        self._relocalize_in_car()
        out = self._via([np.array([inner, 0.0, np.pi]), np.array([-1.0, 0.0, 0.0])], "get off the elevator")
        if not out:
            return out
        fit = self._relocalize()  # facing the door again: the elevator model re-anchors the odometry
        turn_to(self.robot, float(wrap_angle(self._E[2] + np.pi)))
        return Outcome(True, evidence={"relocalized": bool(fit)})

    def _relocalize(self, max_shift_m: float = 0.15, max_turn_rad: float = 0.08) -> ElevatorFit | None:
        """Fit the elevator model where it should be and correct the pose estimate (no-op when not found)."""
        pose = self.robot.pose_estimate()
        prior = compose(inverse(pose), self._E)
        fit = self.elevator_model.fit(scan_points(self.robot), prior[:2], 0.8)
        if not isinstance(fit, ElevatorFit):
            return None
        corrected = compose(self._E, inverse(fit.T_robot_elevator))
        d = relative(pose, corrected)
        if np.hypot(d[0], d[1]) > max_shift_m or abs(d[2]) > max_turn_rad:
            return None  # implausible jump: another gap taken for the door
        self.robot.set_pose_estimate(corrected)
        return fit


# ------------------------------------------------------------------------------------------- world
@dataclass
class ElevatorWorld:
    """Everything one trial needs: the simulation, the robot handle, the user, the executor, procedures."""

    building: Building
    sim: BuildingSim
    robot: SimRobot
    user: SimulatedUser
    executor: BuildingExecutor
    procedures: dict[str, Any]


def make_world(
    building: Building,
    rng: np.random.Generator,
    *,
    pointing_error_m: float = 0.1,
    wrong_answers: Mapping[str, list[str]] | None = None,
    encoder_errors: EncoderErrorModel | None = None,
    check_arrival: bool = True,
    reopen_probability: float = 0.0,
) -> ElevatorWorld:
    """Build the simulation of ``building`` with a robot, a simulated user and the sensor procedures.

    ``check_arrival``: the robot reads the car's floor display before it gets off (else it gets off when
    the door opens, as in the paper); ``reopen_probability``: the chance that the door opens once more at
    the departure floor after the floor button was pushed (someone calls the car as it closes).
    """
    sim = BuildingSim(
        building,
        rng,
        errors=encoder_errors if encoder_errors is not None else default_encoder_errors(),
        reopen_probability=reopen_probability,
    )
    sim.car.floor = int(rng.integers(1, building.config.n_floors + 1))  # where the car waits at the start
    robot = SimRobot(sim)
    user = SimulatedUser(
        sim,
        rng,
        pointing_error_m=pointing_error_m,
        wrong_answers={k: list(v) for k, v in (wrong_answers or {}).items()},
    )
    executor = BuildingExecutor(robot, check_arrival=check_arrival)
    procedures = sensing_procedures(sim.omni, radius_m=robot.radius_m, fov_rad=float(sim.scanner.fov_rad))
    for kind in (ELEVATOR_POSE, BUTTON_POSE_AND_VIEW, PANEL_POSE_AND_VIEW):
        if kind in procedures:
            procedures[kind] = replace(procedures[kind], on_pointed=user.record_pointing)
    panel = procedures.get(PANEL_POSE_AND_VIEW)
    if panel is not None:
        procedures[PANEL_POSE_AND_VIEW] = replace(panel, relocalize=executor.relocalize_in_car_if_known)
    return ElevatorWorld(building, sim, robot, user, executor, procedures)


# ------------------------------------------------------------------------------------- evaluations
def _random_hall_pose(rng: np.random.Generator) -> FloatArray:
    x = rng.uniform(-2.4, -1.2)
    y = rng.uniform(-0.8, 0.8)
    heading = rng.normal(0.0, np.deg2rad(20.0))
    return np.array([x, y, heading])


def evaluate_elevator_detection(
    n_worlds: int,
    rng: np.random.Generator,
    *,
    pointing_error_m: float = 0.15,
    pos_tol_m: float = 0.1,
    angle_tol_rad: float = float(np.deg2rad(5.0)),
) -> dict[str, Any]:
    """Laser elevator detection on ``n_worlds`` randomised buildings.

    Per world: one scan from a random hall pose; the model is searched (a) around a pointed door (a true
    positive when the frame is within ``pos_tol_m`` and ``angle_tol_rad`` of the truth, else a false
    positive) and (b) around a pointed plain wall 2-3 m beside the door (any detection is a false positive).
    """
    model = ElevatorModel()
    tp = fp = fn = 0
    pos_err, ang_err, failures = [], [], []
    for k in range(n_worlds):
        b = random_building(rng)
        sim = BuildingSim(b, rng)
        pE = _random_hall_pose(rng)
        sim.teleport(compose(b.T_world_E, pE))
        pts = scan_to_points(sim.scanner.angles_rad, sim.scan())
        T_robot_E = inverse(pE)
        door = T_robot_E[:2] + rng.normal(0, pointing_error_m, 2)
        fit = model.fit(pts, door, 0.6)
        if isinstance(fit, ElevatorFit):
            de = float(np.hypot(*(fit.T_robot_elevator[:2] - T_robot_E[:2])))
            da = float(abs(wrap_angle(fit.T_robot_elevator[2] - T_robot_E[2])))
            if de <= pos_tol_m and da <= angle_tol_rad:
                tp += 1
                pos_err.append(de)
                ang_err.append(da)
            else:
                fp += 1
                failures.append(f"world {k}: wrong elevator pose ({de:.2f} m, {np.rad2deg(da):.1f} deg)")
        else:
            fn += 1
            failures.append(f"world {k}: door missed: {fit.reason}")
        side = float(rng.choice([-1, 1]))
        wall_E = np.array([[0.0, side * rng.uniform(2.0, 2.6)]])
        wall = transform_points(inverse(pE), wall_E)[0]
        fit2 = model.fit(pts, wall, 0.4)
        if fit2:
            fp += 1
            failures.append(f"world {k}: a plain wall taken for an elevator")
    counts = {"true_positives": tp, "false_positives": fp, "false_negatives": fn}
    return {
        "n_worlds": n_worlds,
        "precision": tp / (tp + fp) if tp + fp else 1.0,
        "recall": tp / (tp + fn) if tp + fn else 1.0,
        **counts,
        "mean_position_error_m": float(np.mean(pos_err)) if pos_err else None,
        "mean_angle_error_deg": float(np.rad2deg(np.mean(ang_err))) if ang_err else None,
        "failures": failures,
    }


def evaluate_button_detection(
    n_worlds: int,
    rng: np.random.Generator,
    *,
    detector: ButtonDetector | None = None,
    roi_half_m: float = 0.25,
) -> dict[str, Any]:
    """Button detection on camera views of the hall and car panels of ``n_worlds`` randomised buildings.

    Per world: the hall panel seen from a random hall pose, and the car panel from inside the car; the
    detector searches the area a pointing of radius ``roi_half_m`` covers; detections are matched to the
    true button boxes with IoU >= 0.5.
    """
    det = detector or ButtonDetector(
        min_size_frac=0.04, max_size_frac=0.5, min_score=0.3, repetition_weight=0.0, work_size_px=320
    )
    results = []
    n_views = 0
    for _ in range(n_worlds):
        b = random_building(rng)
        sim = BuildingSim(b, rng)
        views = []
        pE = _random_hall_pose(rng) * np.array([0.6, 1.0, 1.0]) + np.array([-0.3, 0.0, 0.0])
        sim.teleport(compose(b.T_world_E, pE))
        views.append(b.hall_buttons(1)[0])
        sim.car.floor, sim.car.open_at, sim.car.close_at = 1, 0.0, 1e9
        for target in views:
            results.append(_detect_view(sim, b, target, det, roi_half_m, rng))
            n_views += 1
        car = b.car_buttons()
        panel = car[0]
        side = np.sign(panel.centre_E[1])
        d, cd = b.config.door_recess_m, b.config.car_depth_m
        pose_E = np.array(
            [
                d + cd * rng.uniform(0.35, 0.6),
                panel.centre_E[1] - side * rng.uniform(0.6, 0.8),
                float(side * np.pi / 2 + rng.normal(0, 0.15)),
            ]
        )
        sim.teleport(compose(b.T_world_E, pose_E))
        results.append(_detect_view(sim, b, panel, det, roi_half_m, rng))
        n_views += 1
    counts = precision_recall(results)
    return {"n_worlds": n_worlds, "n_views": n_views, **counts.to_dict()}


def _detect_view(
    sim: BuildingSim,
    b: Building,
    target: Any,
    det: ButtonDetector,
    roi_half_m: float,
    rng: np.random.Generator,
) -> Any:
    c = np.array([*b.to_world(target.centre_E[None, :2])[0], target.centre_E[2]])
    rel = transform_points(inverse(sim.pose), c[None, :2])[0] + rng.normal(0, 0.05, 2)
    view, shown, boxes = sim.camera_view(float(np.arctan2(rel[1], rel[0])))
    u, v, depth = view.project(np.array([[rel[0], rel[1], c[2] + rng.normal(0, 0.03)]]))
    half = float(view.camera.f_px * roi_half_m / max(depth[0], 0.2))
    roi = np.array([u[0] - half, v[0] - half, u[0] + half, v[0] + half])
    roi = np.clip(roi, 0, [view.camera.width_px, view.camera.height_px] * 2)
    found = det.detect(view.image, roi)
    inside = _boxes_inside(boxes, roi)
    return match_detections(found.boxes_xyxy, boxes[inside], found.scores)


def _boxes_inside(boxes: FloatArray, roi: FloatArray) -> NDArray[np.bool_]:
    cx, cy = (boxes[:, 0] + boxes[:, 2]) / 2, (boxes[:, 1] + boxes[:, 3]) / 2
    return (cx >= roi[0]) & (cx <= roi[2]) & (cy >= roi[1]) & (cy <= roi[3])


# ----------------------------------------------------------------------------------------- figures
def plot_route(
    path: str | Path,
    building: Building,
    floor: int,
    person_xy: ArrayLike,
    robot_xy: ArrayLike,
    trace_xy: ArrayLike | None = None,
    title: str = "",
) -> Path:
    """Paper Fig. 6: the person's and the robot's tracks during guiding, over the floor's walls (world frame).

    ``trace_xy`` is the memorised (odometry) trace, drawn dashed.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from visnav.eval.plots import save_figure

    walls = building.walls_world(floor, door_open=False, car_here=True)
    fig, ax = plt.subplots(figsize=(6, 6))
    for x0, y0, x1, y1 in walls:
        ax.plot([x0, x1], [y0, y1], color="0.2", lw=1.5)
    p = np.asarray(person_xy, dtype=float).reshape(-1, 2)
    r = np.asarray(robot_xy, dtype=float).reshape(-1, 2)
    if p.size:
        ax.plot(p[:, 0], p[:, 1], color="tab:red", lw=1.5, label="track of the user (LED device)")
    if r.size:
        ax.plot(r[:, 0], r[:, 1], color="tab:blue", lw=1.5, label="track of the robot")
    if trace_xy is not None:
        t = np.asarray(trace_xy, dtype=float).reshape(-1, 2)
        ax.plot(t[:, 0], t[:, 1], "--", color="tab:green", lw=1.0, label="memorised trace (odometry)")
    ax.set_aspect("equal")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.legend(loc="best", fontsize=8)
    ax.set_title(title or f"Route teaching by guiding, floor {floor}")
    out = save_figure(path, fig)
    plt.close(fig)
    return Path(out)


def plot_elevator_fit(
    path: str | Path,
    points_robot: ArrayLike,
    fit: ElevatorFit | None,
    title: str = "Elevator detection from the LRF data",
) -> Path:
    """Paper Fig. 8: laser points (robot frame), wall and door inliers, the gap and the elevator frame."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from visnav.eval.plots import save_figure

    p = np.asarray(points_robot, dtype=float).reshape(-1, 2)
    fig, ax = plt.subplots(figsize=(6, 5))
    ax.scatter(p[:, 0], p[:, 1], s=3, color="0.6", label="laser points")
    ax.plot([0], [0], "k^", ms=8, label="robot position")
    if fit:
        ax.scatter(fit.wall_points[:, 0], fit.wall_points[:, 1], s=5, color="tab:blue", label="wall line")
        ax.scatter(fit.door_points[:, 0], fit.door_points[:, 1], s=5, color="tab:orange", label="door line")
        g = fit.gap_ends
        ax.plot(g[:, 0], g[:, 1], "r-", lw=2, label=f"gap {fit.gap_width_m:.2f} m")
        T = fit.T_robot_elevator
        for d, col in ((0.0, "r"), (np.pi / 2, "g")):
            ax.arrow(T[0], T[1], 0.4 * np.cos(T[2] + d), 0.4 * np.sin(T[2] + d), color=col, width=0.01)
        ax.plot([T[0]], [T[1]], "ro", ms=5, label="elevator frame")
    ax.set_aspect("equal")
    ax.set_xlabel("x [m] (robot)")
    ax.set_ylabel("y [m] (robot)")
    ax.legend(loc="best", fontsize=8)
    ax.set_title(title)
    out = save_figure(path, fig)
    plt.close(fig)
    return Path(out)
