"""The running building simulation: the robot's body (drive with encoder errors, laser, pinhole camera on a
pan unit, omnidirectional camera, manipulator), the elevator's door timing and floor changes, the buttons'
lights and the guiding person.

Truth stays here. The robot side sees only sensor readings (scans, images, odometry) and the outcome of
its own commands; the pipeline wires the two (:mod:`visnav.pipelines.elevator_world`).

Manipulator (paper Fig. 3b "push button"): the fingertip is commanded to a point in the robot frame; the
push happens only when that point is within ``reach_m`` of the arm's shoulder, and it activates a button
only when the fingertip lands within ``tolerance_m`` of the button centre (and within the button's face).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike, NDArray

from visnav.errors import ConfigError, check_positive
from visnav.geometry import compose, inverse, point_segment_distance, transform_points
from visnav.sim.building import DIGIT_HEIGHT_M, Building, ElevatorCar
from visnav.sim.building_render import (
    DisplayState,
    PersonState,
    PointerState,
    render_camera,
    render_omni,
    visible_buttons,
)
from visnav.sim.odometry import EncoderErrorModel
from visnav.sim.robot import DiffDriveParams, arc_step
from visnav.sim.scanner import RangeScanner
from visnav.vision.robot_cameras import CameraView, LevelCamera, OmniCamera

FloatArray = NDArray[np.float64]

__all__ = ["ArmModel", "PushResult", "Person", "BuildingSim", "default_scanner"]


def default_scanner() -> RangeScanner:
    """A 270 deg, 0.5 deg, 8 m laser at the robot centre with 1 cm noise."""
    return RangeScanner(
        max_range_m=8.0,
        fov_rad=float(np.deg2rad(270.0)),
        angular_resolution_rad=float(np.deg2rad(0.5)),
        range_noise_std_m=0.01,
    )


@dataclass(frozen=True, kw_only=True)
class ArmModel:
    """A pushing arm: shoulder at ``shoulder_xyz_robot`` [m]; reach radius; fingertip tolerance."""

    shoulder_xyz_robot: tuple[float, float, float] = (0.15, 0.0, 0.9)
    reach_m: float = 0.6
    tolerance_m: float = 0.02
    fingertip_noise_m: float = 0.004

    def __post_init__(self) -> None:
        check_positive("reach_m", self.reach_m)
        check_positive("tolerance_m", self.tolerance_m)
        if self.fingertip_noise_m < 0:
            raise ConfigError(f"fingertip_noise_m ({self.fingertip_noise_m!r}) must be >= 0")


@dataclass(frozen=True)
class PushResult:
    """What the arm reports: whether the target was within reach and whether it met resistance."""

    reached: bool
    contact: bool
    reason: str = ""


@dataclass
class Person:
    """The guide: walks ``path_xy`` (world) at ``speed_mps``, waiting while the robot is far behind."""

    path_xy: FloatArray
    speed_mps: float = 0.6
    wait_distance_m: float = 2.5
    device_visible: bool = True
    s_m: float = 0.0

    def __post_init__(self) -> None:
        self.path_xy = np.asarray(self.path_xy, dtype=float).reshape(-1, 2)
        seg = np.linalg.norm(np.diff(self.path_xy, axis=0), axis=1)
        self._cum = np.concatenate([[0.0], np.cumsum(seg)])

    @property
    def length_m(self) -> float:
        return float(self._cum[-1])

    @property
    def xy(self) -> FloatArray:
        s = min(self.s_m, self.length_m)
        return np.array(
            [np.interp(s, self._cum, self.path_xy[:, 0]), np.interp(s, self._cum, self.path_xy[:, 1])]
        )

    @property
    def arrived(self) -> bool:
        return self.s_m >= self.length_m

    def step(self, dt_s: float, robot_xy: FloatArray) -> None:
        if float(np.hypot(*(self.xy - robot_xy))) < self.wait_distance_m:
            self.s_m = min(self.s_m + self.speed_mps * dt_s, self.length_m)


@dataclass
class BuildingSim:
    """State and physics of one robot in one building (see the module docstring)."""

    building: Building
    rng: np.random.Generator
    errors: EncoderErrorModel = field(default_factory=EncoderErrorModel.ideal)
    params: DiffDriveParams = field(default_factory=lambda: DiffDriveParams(robot_radius_m=0.25))
    scanner: RangeScanner = field(default_factory=default_scanner)
    camera: LevelCamera = field(default_factory=LevelCamera)
    omni: OmniCamera = field(default_factory=OmniCamera)
    arm: ArmModel = field(default_factory=ArmModel)
    dt_s: float = 0.1
    # probability that, after a car button is pushed, someone calls the car at its floor as the door closes,
    # so that the door opens once more before the car leaves (what a robot that does not read the floor
    # display takes for its arrival)
    reopen_probability: float = 0.0
    # called after every simulation step (a live view paces and draws the simulation here)
    on_tick: Callable[[], None] | None = None

    def __post_init__(self) -> None:
        self.car = ElevatorCar(self.building.config)
        self.t_s = 0.0
        self.last_image: NDArray[np.uint8] | None = None
        self.reset(1)

    # -------------------------------------------------------------------------------------- state
    def reset(self, floor: int = 1, pose_world: ArrayLike | None = None) -> None:
        """Put the robot at ``pose_world`` (default: floor's start) with its odometry equal to it."""
        self.floor = floor
        self.pose = (
            self.building.start_pose_world(floor)
            if pose_world is None
            else np.asarray(pose_world, dtype=float).reshape(3)
        ).copy()
        self.odom = self.pose.copy()
        self.lit: set[str] = set()
        self.person: Person | None = None
        self.pointer: tuple[PointerState, float] | None = None  # the device held up, until that time [s]
        self.last_view: tuple[list, FloatArray] | None = None
        self.last_yaw_rad = 0.0
        self.last_push: tuple[str | None, float] | None = None
        self.bumps = 0
        self.true_track: list[tuple[float, int, float, float, float]] = []
        self.odom_track: list[tuple[float, int, float, float, float]] = []
        self.person_track: list[tuple[float, float, float]] = []
        self._log()

    def _log(self) -> None:
        self.true_track.append((self.t_s, self.floor, *self.pose))
        self.odom_track.append((self.t_s, self.floor, *self.odom))
        if self.person is not None:
            self.person_track.append((self.t_s, *self.person.xy))

    @property
    def car_here(self) -> bool:
        """The car stands at the robot's floor, or the robot rides in it."""
        return (self.car.floor == self.floor and self.car.trip is None) or self.inside_car()

    def door_open(self) -> bool:
        return self.car.floor == self.floor and self.car.trip is None and self.car.door_open(self.t_s)

    def walls(self) -> FloatArray:
        return self.building.walls_world(self.floor, door_open=self.door_open(), car_here=self.car_here)

    def pose_E(self) -> FloatArray:
        """True robot pose in the elevator frame (for evaluation and the simulated user)."""
        return compose(inverse(self.building.T_world_E), self.pose)

    def inside_car(self) -> bool:
        return bool(self.building.inside_car_E(self.pose_E()[:2])[0])

    # ------------------------------------------------------------------------------------ sensors
    def scan(self) -> FloatArray:
        """One laser scan (B,) [m] in the scanner frame (``self.scanner.angles_rad``)."""
        return self.scanner.scan(self.walls(), self.pose, self.rng)

    def person_state(self) -> PersonState | None:
        """The guide as the cameras see them (with the device held up while pointing)."""
        pointer = self.pointing()
        if self.person is None:
            return None
        return PersonState(
            self.person.xy, self.person.device_visible, pointer.xyz if pointer is not None else None
        )

    def omni_image(self, rng: np.random.Generator | None = None, *, noise: bool = True) -> NDArray[np.uint8]:
        """The omnidirectional panorama (image noise from ``rng``, default the simulation's)."""
        return render_omni(
            self.walls(),
            self.pose,
            self.omni,
            self.person_state(),
            wall_grey=self.building.wall_grey,
            rng=(rng if rng is not None else self.rng) if noise else None,
        )

    def display_state(self) -> DisplayState | None:
        """The car's floor display when the car (and so its front wall) is at the robot's floor."""
        if not self.car_here:
            return None
        b = self.building
        c = b.floor_display_E()
        xy = b.to_world(c[None, :2])[0]
        return DisplayState(
            np.array([xy[0], xy[1], c[2]]),
            float(b.T_world_E[2]),
            self.car.shown_floor(self.t_s),
            DIGIT_HEIGHT_M,
        )

    def pointing(self) -> PointerState | None:
        """The device held up to point, while it is (see :meth:`point_with_device`)."""
        if self.pointer is None:
            return None
        state, until = self.pointer
        if self.t_s > until:
            self.pointer = None
            return None
        return state

    def render_view(
        self, yaw_rad: float, rng: np.random.Generator | None = None, *, noise: bool = True
    ) -> tuple[CameraView, list, FloatArray]:
        """Pinhole image with the pan unit at ``yaw_rad`` (no side effect: the console's live view)."""
        buttons = visible_buttons(self.building, self.floor, self.car_here, self.car.floor)
        return render_camera(
            self.building,
            self.walls(),
            buttons,
            self.lit,
            self.pose,
            float(yaw_rad),
            self.camera,
            rng=(rng if rng is not None else self.rng) if noise else None,
            display=self.display_state(),
            pointer=self.pointing(),
        )

    def camera_view(self, yaw_rad: float) -> tuple[CameraView, list, FloatArray]:
        """Pinhole image with the pan unit at ``yaw_rad``; also the true buttons shown and their boxes."""
        view, shown, boxes = self.render_view(yaw_rad)
        self.last_view = (shown, boxes)
        self.last_yaw_rad = float(yaw_rad)
        self.last_image = view.image
        return view, shown, boxes

    # ------------------------------------------------------------------------------------ actions
    def advance(self, dt_s: float) -> None:
        """Let time pass (the person walks, the elevator runs)."""
        n = max(int(round(dt_s / self.dt_s)), 1)
        for _ in range(n):
            self._tick(self.dt_s)

    def _tick(self, dt: float) -> None:
        self.t_s += dt
        occupied = self.car_here and self.building.in_doorway_E(self.pose_E()[:2], self.params.robot_radius_m)
        was_floor, had_trip = self.car.floor, self.car.trip is not None
        self.car.update(self.t_s, doorway_occupied=occupied)
        if had_trip and self.car.trip is None:  # arrival: car buttons go dark, the hall call light too
            self.lit = {
                n for n in self.lit if not n.startswith("car_") and not n.endswith(f"f{self.car.floor}")
            }
            if self.inside_car():
                self.floor = self.car.floor
        if self.door_open():  # the car answered: the hall call lamps of this floor go dark
            self.lit = {n for n in self.lit if not (n.startswith("call_") and n.endswith(f"_f{self.floor}"))}
        if was_floor != self.car.floor and self.car.trip is None and self.inside_car():
            self.floor = self.car.floor
        if self.person is not None:
            self.person.step(dt, self.pose[:2])
        if self.on_tick is not None:
            self.on_tick()

    def drive(self, v_mps: float, omega_radps: float, dt_s: float) -> bool:
        """Drive with constant body speeds for ``dt_s``; stops (False) when the move would collide."""
        moved = True
        n = max(int(round(dt_s / self.dt_s)), 1)
        for _ in range(n):
            moved &= self._drive_step(v_mps, omega_radps, self.dt_s)
            self._tick(self.dt_s)
            self._log()
        return moved

    def _drive_step(self, v: float, w: float, dt: float) -> bool:
        r, b = self.params.wheel_radius_m, self.params.track_m
        ds, dth = v * dt, w * dt
        dphi_l, dphi_r = (ds - 0.5 * b * dth) / r, (ds + 0.5 * b * dth) / r
        noise = self.rng.standard_normal(2)
        ds_t, dth_t = self.errors.true_increments(dphi_l, dphi_r, self.params, noise)
        new = arc_step(self.pose, float(ds_t), float(dth_t))
        clearance = point_segment_distance(new[None, :2], self.walls()).min()
        if (
            clearance < self.params.robot_radius_m - 0.03
            and clearance < point_segment_distance(self.pose[None, :2], self.walls()).min()
        ):
            self.bumps += 1
            return False
        self.pose = new
        self.odom = arc_step(self.odom, ds, dth)
        return True

    def push(self, target_xyz_robot: ArrayLike) -> PushResult:
        """Move the fingertip to ``target_xyz_robot`` [m] and push (takes 2 s)."""
        p = np.asarray(target_xyz_robot, dtype=float).reshape(3)
        shoulder = np.asarray(self.arm.shoulder_xyz_robot, dtype=float)
        self.advance(2.0)
        if float(np.linalg.norm(p - shoulder)) > self.arm.reach_m:
            return PushResult(
                False,
                False,
                f"target {np.linalg.norm(p - shoulder):.2f} m from the shoulder "
                f"(reach {self.arm.reach_m:.2f} m)",
            )
        tip = p + self.rng.normal(0.0, self.arm.fingertip_noise_m, 3)
        tip_w = np.array([*transform_points(self.pose, tip[None, :2])[0], tip[2]])
        wall_dist = float(point_segment_distance(tip_w[None, :2], self.walls()).min())
        best, best_off = None, np.inf
        for bt in visible_buttons(self.building, self.floor, self.car_here, self.car.floor):
            c = np.array([*self.building.to_world(bt.centre_E[None, :2])[0], bt.centre_E[2]])
            n = bt.normal_rad + self.building.T_world_E[2]
            d = tip_w - c
            depth = float(d[0] * np.cos(n) + d[1] * np.sin(n))  # > 0: in front of the face
            lateral = float(-d[0] * np.sin(n) + d[1] * np.cos(n))
            off = float(np.hypot(lateral, d[2]))
            if -0.06 <= depth <= 0.04 and off < best_off:
                best, best_off = bt, off
        self.last_push = (best.name if best is not None else None, best_off)
        if best is not None and best_off <= min(self.arm.tolerance_m, best.size_m / 2):
            self._activate(best.name)
            return PushResult(True, True)
        contact = wall_dist < 0.06
        return PushResult(True, contact, "" if contact else "the fingertip touched nothing")

    def _activate(self, name: str) -> None:
        bt = self.building.button(name)
        if not bt.lights:
            return
        if bt.floor is not None:
            if not (self.car_here and self.car.door_open(self.t_s)):
                self.lit.add(name)
            self.car.call(self.t_s, bt.floor)
        elif bt.target_floor is not None and self.inside_car():
            if bt.target_floor != self.car.floor:
                self.lit.add(name)
            had_trip = self.car.trip is not None or self.car.pending_trip is not None
            self.car.press(self.t_s, bt.target_floor)
            if not had_trip and self.car.trip is not None and self.rng.random() < self.reopen_probability:
                self.car.reopen_before_departure(self.t_s)

    def start_guide(
        self, path_world: ArrayLike, *, speed_mps: float = 0.6, device_visible: bool = True
    ) -> None:
        """The person starts walking ``path_world`` (N, 2) holding the LED device."""
        self.person = Person(
            np.asarray(path_world, dtype=float), speed_mps=speed_mps, device_visible=device_visible
        )
        self._log()

    def stop_guide(self) -> None:
        self.person = None
        self.pointer = None

    def point_with_device(self, xyz_world: ArrayLike, stand_xy: ArrayLike, *, hold_s: float = 1.0) -> None:
        """The person stands at ``stand_xy`` (world) and holds the LED device up at ``xyz_world`` [m] for
        ``hold_s`` seconds (a pointing gesture the robot's cameras see), then lowers it."""
        self.person = Person(np.asarray(stand_xy, dtype=float).reshape(1, 2).repeat(2, axis=0))
        self.person.s_m = self.person.length_m
        self.pointer = (PointerState(np.asarray(xyz_world, dtype=float).reshape(3)), self.t_s + hold_s)
        self._log()

    def walk_guide(self, dxy_m: ArrayLike) -> bool:
        """Move the guide by ``dxy_m`` (world) unless that takes them through a wall (keyboard walking in
        the console); starts a guide at the robot's side when there is none. Returns whether they moved."""
        d = np.asarray(dxy_m, dtype=float).reshape(2)
        if self.person is None:
            ahead = self.pose[:2] + 0.8 * np.array([np.cos(self.pose[2]), np.sin(self.pose[2])])
            self.person = Person(np.vstack([ahead, ahead]))
            self.person.s_m = self.person.length_m
        here = self.person.xy
        new = here + d
        if point_segment_distance(new[None, :], self.walls()).min() < 0.2 or self._crosses_wall(here, new):
            return False
        self.person = Person(np.vstack([new, new]), device_visible=self.person.device_visible)
        self.person.s_m = self.person.length_m
        return True

    def _crosses_wall(self, a: FloatArray, b: FloatArray) -> bool:
        from visnav.geometry import ray_segment_intersection

        step = b - a
        dist = float(np.hypot(*step))
        if dist < 1e-9:
            return False
        r = float(ray_segment_intersection(a, float(np.arctan2(step[1], step[0])), self.walls())[0])
        return r <= dist + 0.2

    def teleport(
        self, pose_world: ArrayLike, *, floor: int | None = None, odometry_noise_m: float = 0.0
    ) -> None:
        """The person takes the robot somewhere (eager teaching): the odometry follows the true motion
        (same map frame) plus ``odometry_noise_m`` of position noise."""
        new = np.asarray(pose_world, dtype=float).reshape(3).copy()
        T_odom_world = compose(self.odom, inverse(self.pose))
        self.pose = new
        if floor is not None:
            self.floor = floor
        odom = compose(T_odom_world, new)
        if odometry_noise_m > 0:
            odom[:2] += self.rng.normal(0.0, odometry_noise_m, 2)
        self.odom = odom
        self._log()
