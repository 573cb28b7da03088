"""A simulated office building: floors joined by an elevator (Iwase, Miura, Shirai, "Teaching a mobile
robot to take elevators", Figs. 4, 7, 8).

Geometry is built in the **elevator frame** ``E`` of the paper (Fig. 8): origin at the centre of the wall
gap in front of the door, ``x`` perpendicular to the hall wall pointing into the car, ``y`` along the wall,
``z`` up. Each floor's world frame is ``T_world_E`` away (one random SE(2) pose for the whole building,
since the shaft is vertical). Per floor, in ``E`` (metres)::

    hall        x in [-hall_depth, 0],  y in [-hall_half_width, hall_half_width]
    corridor    leaves the hall's side wall y = -hall_half_width, straight or with an L turn
    door gap    y in [-gap/2, gap/2] at x = 0; jambs to the door plane x = recess
    door        segment x = recess (present while closed)
    car         box x in [recess, recess + car_depth], |y| <= car_width / 2

The hall call button hangs on the wall ``x = 0`` beside the gap (faces ``-x``); the car panel hangs on a
car side wall (faces into the car) with one button per floor in a grid. Button shapes are circular or
rectangular. The :class:`ElevatorCar` runs the door timing: the door opens ``open_delay_s`` after a
call at the car's floor (plus travel time), stays open ``hold_open_s`` (longer while something stands in
the doorway), and a floor button pushed inside closes it and moves the car.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from visnav.errors import ConfigError, check_positive
from visnav.geometry import point_segment_distance, transform_points
from visnav.sim.world import World, polygon_edges

FloatArray = NDArray[np.float64]

__all__ = [
    "Button",
    "FloorPlan",
    "BuildingConfig",
    "Building",
    "ElevatorCar",
    "random_building",
    "office_building",
    "small_building",
    "DISPLAY_HEIGHT_M",
    "DISPLAY_OFFSET_M",
    "DIGIT_HEIGHT_M",
]

# The car's floor display: one seven-segment digit on the car's front wall (inside, facing into the car),
# beside the door on the +y side of the elevator frame; centre height above the floor, offset of its centre
# from the gap's edge along y, and digit height [m] (the nominal values; the task model's object model
# ``floor_display`` carries what the robot knows of them).
DISPLAY_HEIGHT_M = 1.5
DISPLAY_OFFSET_M = 0.075
DIGIT_HEIGHT_M = 0.09


@dataclass(frozen=True, kw_only=True)
class Button:
    """A push button on a wall.

    Parameters
    ----------
    name : str
        ``"call_up"``, ``"call_down"``, ``"car_<floor>"`` ...
    centre_E : array of shape (3,)
        Centre in the elevator frame [m] (``z`` above the floor).
    normal_rad : float
        Direction the button faces in the elevator frame [rad].
    shape : str
        ``"circle"`` or ``"rect"``.
    size_m : float
        Diameter (circle) or side (rect) of the push surface [m].
    floor : int or None
        Floor the hall button is on (``None`` for a button inside the car).
    target_floor : int or None
        For a car button, the floor it sends the car to.
    lights : bool
        ``False`` for a broken button that does not light (a wrong answer in the tests).
    """

    name: str
    centre_E: FloatArray
    normal_rad: float
    shape: str
    size_m: float
    floor: int | None = None
    target_floor: int | None = None
    lights: bool = True

    def __post_init__(self) -> None:
        c = np.asarray(self.centre_E, dtype=float).reshape(-1)
        if c.shape != (3,):
            raise ConfigError(f"centre_E of {self.name!r} must be (x, y, z)")
        object.__setattr__(self, "centre_E", c)
        if self.shape not in ("circle", "rect"):
            raise ConfigError(f"shape of {self.name!r} ({self.shape!r}) must be 'circle' or 'rect'")
        check_positive("size_m", self.size_m)

    @property
    def right_E(self) -> FloatArray:
        """Unit vector along the wall, to the right of a viewer facing the button, shape (2,)."""
        return np.array([np.sin(self.normal_rad), -np.cos(self.normal_rad)])


@dataclass(frozen=True, kw_only=True)
class FloorPlan:
    """The corridor shape of one floor, in the elevator frame (see the module docstring)."""

    hall_depth_m: float = 4.0
    hall_half_width_m: float = 3.5
    corridor_x_m: float = -2.5  # x of the corridor's left edge where it leaves the hall
    corridor_width_m: float = 2.0
    corridor_length_m: float = 7.0
    turn_length_m: float = 0.0  # > 0: an L turn towards -x of this length

    def outline_E(self) -> FloatArray:
        """Counter-clockwise outline of hall + corridor, shape (K, 2); its last edge is the elevator wall."""
        D, H, c0, wc = self.hall_depth_m, self.hall_half_width_m, self.corridor_x_m, self.corridor_width_m
        L1, L2 = self.corridor_length_m, self.turn_length_m
        pts = [(0.0, H), (-D, H), (-D, -H), (c0, -H)]
        if L2 > 0:
            pts += [(c0, -H - L1 + wc), (c0 - L2, -H - L1 + wc), (c0 - L2, -H - L1), (c0 + wc, -H - L1)]
        else:
            pts += [(c0, -H - L1), (c0 + wc, -H - L1)]
        pts += [(c0 + wc, -H), (0.0, -H)]
        return np.asarray(pts, dtype=float)

    def far_end_E(self) -> FloatArray:
        """A point 1.4 m before the corridor's far end (start or goal of a run), shape (2,)."""
        H, c0, wc = self.hall_half_width_m, self.corridor_x_m, self.corridor_width_m
        L1, L2 = self.corridor_length_m, self.turn_length_m
        if L2 > 0:
            return np.array([c0 - L2 + 1.4, -H - L1 + wc / 2])
        return np.array([c0 + wc / 2, -H - L1 + 1.4])

    def hall_point_E(self) -> FloatArray:
        """The middle of the hall, 1.8 m in front of the door, shape (2,)."""
        return np.array([-min(1.8, self.hall_depth_m - 0.6), 0.0])


@dataclass(frozen=True, kw_only=True)
class BuildingConfig:
    """Elevator and building parameters shared by all floors (see the module docstring)."""

    n_floors: int = 2
    gap_width_m: float = 1.0
    door_recess_m: float = 0.18
    car_depth_m: float = 1.6
    car_width_m: float = 1.6
    open_delay_s: float = 4.0
    hold_open_s: float = 10.0
    travel_s_per_floor: float = 4.0
    close_after_push_s: float = 2.0

    def __post_init__(self) -> None:
        if self.n_floors < 2:
            raise ConfigError(f"n_floors ({self.n_floors!r}) must be >= 2")
        for name in (
            "gap_width_m",
            "door_recess_m",
            "car_depth_m",
            "car_width_m",
            "open_delay_s",
            "hold_open_s",
            "travel_s_per_floor",
            "close_after_push_s",
        ):
            check_positive(name, getattr(self, name))
        if self.gap_width_m > self.car_width_m - 0.2:
            raise ConfigError(
                f"gap_width_m ({self.gap_width_m!r}) must be <= car_width_m - 0.2 "
                f"({self.car_width_m - 0.2!r})"
            )


@dataclass
class ElevatorCar:
    """The door timing and the car's floor: a small event-driven state machine (times in seconds).

    ``door_open(t)`` is True between ``open_at`` and ``close_at``; a call at the car's floor while the door
    is closed schedules an opening ``open_delay_s`` later (plus travel time from another floor); a car
    button schedules a closing ``close_after_push_s`` later, a trip, and an opening on arrival.
    """

    config: BuildingConfig
    floor: int = 1
    open_at: float = np.inf
    close_at: float = np.inf
    trip: tuple[float, int] | None = None  # (arrival time, destination floor)
    pending_trip: tuple[float, int] | None = None  # (departure time, destination) after a reopening
    log: list[tuple[float, str]] = field(default_factory=list)

    def door_open(self, t_s: float) -> bool:
        return bool(self.open_at <= t_s < self.close_at)

    def shown_floor(self, t_s: float) -> int:
        """The floor display's digit: the car's floor; the next one from half-way through a trip."""
        if self.trip is None:
            return int(self.floor)
        arrival, dest = self.trip
        half = 0.5 * abs(dest - self.floor) * self.config.travel_s_per_floor
        return int(dest if t_s >= arrival - half else self.floor)

    def reopen_before_departure(self, t_s: float, hold_s: float = 10.0) -> None:
        """Someone at the car's floor pushes the call button as the door closes after a car-button push: the
        door opens again at this floor for ``hold_s`` before the car leaves (a disturbance that a robot
        which does not check its arrival takes for the arrival)."""
        if self.trip is None:
            return
        travel = abs(self.trip[1] - self.floor) * self.config.travel_s_per_floor
        depart = self.trip[0] - travel
        self.open_at, self.close_at = depart + 1.0, depart + 1.0 + hold_s
        self.log.append((depart + 1.0, f"door reopened at floor {self.floor} (a hall call)"))
        self.pending_trip = (self.close_at, self.trip[1])  # the trip starts when the door has closed again
        self.trip = None

    def update(self, t_s: float, doorway_occupied: bool = False) -> None:
        """Advance the state to time ``t_s``; an occupied doorway keeps an open door from closing."""
        if self.pending_trip is not None and t_s >= self.close_at:
            depart, dest = self.pending_trip
            travel = abs(dest - self.floor) * self.config.travel_s_per_floor
            self.trip = (max(depart, self.close_at) + travel, dest)
            self.pending_trip = None
            self.open_at = self.close_at = np.inf
        if self.trip is not None and t_s >= self.trip[0]:
            self.floor = self.trip[1]
            self.log.append((self.trip[0], f"arrived at floor {self.floor}"))
            self.open_at, self.close_at = self.trip[0] + 1.0, self.trip[0] + 1.0 + self.config.hold_open_s
            self.trip = None
        if doorway_occupied and self.open_at <= t_s < self.close_at and self.close_at <= t_s + 0.5:
            self.close_at = t_s + 2.0  # the door's light curtain holds it open
            if self.pending_trip is not None:
                self.pending_trip = (self.close_at, self.pending_trip[1])
            if self.trip is not None:
                self.trip = (max(self.trip[0], self.close_at + self.config.travel_s_per_floor), self.trip[1])

    def call(self, t_s: float, floor: int) -> None:
        """A hall call button was pushed at ``floor``."""
        self.update(t_s)
        self.log.append((t_s, f"call at floor {floor}"))
        if self.trip is not None:
            return
        if self.floor == floor and self.door_open(t_s):
            self.close_at = max(self.close_at, t_s + self.config.hold_open_s)
            return
        travel = abs(self.floor - floor) * self.config.travel_s_per_floor
        self.floor = floor  # the car is assumed to travel straight to the caller
        self.open_at = t_s + self.config.open_delay_s + travel
        self.close_at = self.open_at + self.config.hold_open_s

    def press(self, t_s: float, floor: int) -> None:
        """A car button for ``floor`` was pushed inside the car."""
        self.update(t_s)
        self.log.append((t_s, f"car button {floor}"))
        if floor == self.floor or self.trip is not None or self.pending_trip is not None:
            return
        depart = t_s + self.config.close_after_push_s
        if self.door_open(t_s):
            self.close_at = depart
        else:
            self.open_at = self.close_at = np.inf
        self.trip = (depart + abs(self.floor - floor) * self.config.travel_s_per_floor, floor)


@dataclass(frozen=True, kw_only=True)
class Building:
    """Floors, the elevator and its buttons, placed in the world by ``T_world_E``.

    Attributes
    ----------
    config : BuildingConfig
    floors : tuple of FloorPlan
        ``floors[k]`` is floor ``k + 1``.
    T_world_E : array of shape (3,)
        Pose of the elevator frame in every floor's world frame.
    buttons : tuple of Button
        Hall call buttons (``floor`` set) and car buttons (``target_floor`` set).
    panel_side : int
        +1 when the car panel is on the car's +y wall, -1 on its -y wall.
    wall_grey : int
        Grey level of the walls in camera images (0-255).
    display_height_m : float
        Height of the floor display's centre above the car floor [m] (:meth:`floor_display_E`).
    """

    config: BuildingConfig
    floors: tuple[FloorPlan, ...]
    T_world_E: FloatArray
    buttons: tuple[Button, ...]
    panel_side: int = -1
    wall_grey: int = 170
    display_height_m: float = DISPLAY_HEIGHT_M

    def __post_init__(self) -> None:
        if len(self.floors) != self.config.n_floors:
            raise ConfigError(f"{len(self.floors)} floor plans for n_floors={self.config.n_floors}")
        object.__setattr__(self, "T_world_E", np.asarray(self.T_world_E, dtype=float).reshape(3))

    # -------------------------------------------------------------------------------- geometry (E)
    def _hall_walls_E(self, floor: int) -> FloatArray:
        """Hall + corridor walls with the door gap and the jambs, shape (M, 4), elevator frame."""
        plan = self.floors[floor - 1]
        edges = polygon_edges(plan.outline_E())[:-1]  # drop the elevator wall (0,-H) -> (0,H)
        H, g, d = plan.hall_half_width_m, self.config.gap_width_m, self.config.door_recess_m
        extra = np.array(
            [
                [0.0, -H, 0.0, -g / 2],
                [0.0, g / 2, 0.0, H],  # the elevator wall beside the gap
                [0.0, -g / 2, d, -g / 2],
                [0.0, g / 2, d, g / 2],  # jambs
            ]
        )
        return np.vstack([edges, extra])

    def _car_walls_E(self) -> FloatArray:
        g, d = self.config.gap_width_m, self.config.door_recess_m
        cd, cw = self.config.car_depth_m, self.config.car_width_m
        return np.array(
            [
                [d, g / 2, d, cw / 2],
                [d, cw / 2, d + cd, cw / 2],
                [d + cd, cw / 2, d + cd, -cw / 2],
                [d + cd, -cw / 2, d, -cw / 2],
                [d, -cw / 2, d, -g / 2],
            ]
        )

    def floor_display_E(self) -> FloatArray:
        """Centre (3,) of the car's floor display in the elevator frame [m]; it faces +x (into the car)."""
        g, d = self.config.gap_width_m, self.config.door_recess_m
        return np.array([d, g / 2 + DISPLAY_OFFSET_M, self.display_height_m])

    def door_segment_E(self) -> FloatArray:
        d, g = self.config.door_recess_m, self.config.gap_width_m
        return np.array([[d, -g / 2, d, g / 2]])

    def walls_world(self, floor: int, *, door_open: bool, car_here: bool) -> FloatArray:
        """Obstacle segments of ``floor`` in its world frame, shape (M, 4)."""
        self._check_floor(floor)
        parts = [self._hall_walls_E(floor)]
        if car_here:
            parts.append(self._car_walls_E())
        if not door_open:
            parts.append(self.door_segment_E())
        seg = np.vstack(parts)
        a = transform_points(self.T_world_E, seg[:, :2])
        b = transform_points(self.T_world_E, seg[:, 2:])
        return np.hstack([a, b])

    def world(self, floor: int, *, door_open: bool, car_here: bool = True) -> World:
        """A :class:`~visnav.sim.world.World` of one floor (for the range scanner and free-space checks)."""
        walls = self.walls_world(floor, door_open=door_open, car_here=car_here)
        pts = walls.reshape(-1, 2)
        lo, hi = pts.min(axis=0) - 0.5, pts.max(axis=0) + 0.5
        return World(bounds_m=np.concatenate([lo, hi]), walls=walls)

    def to_world(self, points_E: FloatArray) -> FloatArray:
        return transform_points(self.T_world_E, np.asarray(points_E, dtype=float))

    def start_pose_world(self, floor: int = 1) -> FloatArray:
        """Robot start at the far end of the corridor, facing back along it, shape (3,)."""
        plan = self.floors[floor - 1]
        p = plan.far_end_E()
        toward = plan.hall_point_E() - p
        heading_E = np.arctan2(toward[1], toward[0]) if plan.turn_length_m <= 0 else 0.0
        xy = self.to_world(p[None, :])[0]
        return np.array([xy[0], xy[1], heading_E + self.T_world_E[2]])

    def goal_xy_world(self, floor: int) -> FloatArray:
        return self.to_world(self.floors[floor - 1].far_end_E()[None, :])[0]

    def inside_car_E(self, xy_E: FloatArray) -> NDArray[np.bool_]:
        p = np.atleast_2d(xy_E)
        d, cd, cw = self.config.door_recess_m, self.config.car_depth_m, self.config.car_width_m
        return (p[:, 0] > d) & (p[:, 0] < d + cd) & (np.abs(p[:, 1]) < cw / 2)

    def in_doorway_E(self, xy_E: FloatArray, radius_m: float) -> bool:
        p = np.asarray(xy_E, dtype=float).reshape(2)
        g, d = self.config.gap_width_m, self.config.door_recess_m
        return bool(-radius_m < p[0] < d + radius_m and abs(p[1]) < g / 2 + radius_m)

    def hall_buttons(self, floor: int) -> list[Button]:
        return [b for b in self.buttons if b.floor == floor]

    def car_buttons(self) -> list[Button]:
        return [b for b in self.buttons if b.target_floor is not None]

    def button(self, name: str) -> Button:
        for b in self.buttons:
            if b.name == name:
                return b
        raise ConfigError(f"no button named {name!r} (have: {', '.join(b.name for b in self.buttons)})")

    def _check_floor(self, floor: int) -> None:
        if not 1 <= floor <= self.config.n_floors:
            raise ConfigError(f"floor ({floor!r}) must be in 1..{self.config.n_floors}")

    def clearance_world(self, floor: int, xy_world: FloatArray, *, door_open: bool, car_here: bool) -> float:
        walls = self.walls_world(floor, door_open=door_open, car_here=car_here)
        return float(point_segment_distance(np.asarray(xy_world).reshape(1, 2), walls).min())


# ------------------------------------------------------------------------------------------ factories
def _hall_buttons(
    config: BuildingConfig,
    floor: int,
    side: int,
    height: float,
    shape: str,
    size: float,
    broken: bool = False,
) -> list[Button]:
    y = side * (config.gap_width_m / 2 + 0.35)
    out = []
    if floor < config.n_floors:
        out.append(
            Button(
                name=f"call_up_f{floor}",
                centre_E=np.array([0.0, y, height + 0.06]),
                normal_rad=np.pi,
                shape=shape,
                size_m=size,
                floor=floor,
                lights=not broken,
            )
        )
    if floor > 1:
        out.append(
            Button(
                name=f"call_down_f{floor}",
                centre_E=np.array([0.0, y, height - 0.06]),
                normal_rad=np.pi,
                shape=shape,
                size_m=size,
                floor=floor,
            )
        )
    # a fire-service button beside the call buttons: same look, but it never lights (a wrong answer target)
    y_fire = y + side * 0.16
    out.append(
        Button(
            name=f"fire_service_f{floor}",
            centre_E=np.array([0.0, y_fire, height]),
            normal_rad=np.pi,
            shape=shape,
            size_m=size,
            floor=floor,
            lights=False,
        )
    )
    return out


def _car_buttons(
    config: BuildingConfig, side: int, shape: str, size: float, x_panel: float, z_top: float, n_cols: int
) -> list[Button]:
    y_wall = side * config.car_width_m / 2
    normal = -side * np.pi / 2  # faces into the car
    pitch = 2.2 * size
    out = []
    for k in range(config.n_floors):
        row, col = divmod(k, n_cols)
        # columns run along +x (the car's depth) for a viewer facing the wall
        out.append(
            Button(
                name=f"car_{k + 1}",
                centre_E=np.array([x_panel + col * pitch, y_wall, z_top - row * pitch]),
                normal_rad=normal,
                shape=shape,
                size_m=size,
                target_floor=k + 1,
            )
        )
    return out


def office_building() -> Building:
    """The built-in two-floor office (``--world office``): straight corridor on floor 1, L on floor 2."""
    config = BuildingConfig()
    floors = (
        FloorPlan(corridor_x_m=-2.6, corridor_length_m=7.0),
        FloorPlan(corridor_x_m=-2.4, corridor_length_m=4.0, turn_length_m=5.0),
    )
    buttons = _hall_buttons(config, 1, +1, 1.05, "circle", 0.06) + _hall_buttons(
        config, 2, +1, 1.05, "circle", 0.06
    )
    buttons += _car_buttons(config, -1, "rect", 0.05, config.door_recess_m + 0.35, 1.25, 2)
    return Building(
        config=config, floors=floors, T_world_E=np.array([12.0, 8.0, np.pi / 2]), buttons=tuple(buttons)
    )


def small_building() -> Building:
    """A small two-floor office (``--world small``, the console's browser tests): a short straight corridor
    on each floor, the same elevator and buttons as :func:`office_building`."""
    office = office_building()
    floors = (
        FloorPlan(hall_depth_m=3.5, hall_half_width_m=3.0, corridor_x_m=-2.6, corridor_length_m=3.0),
        FloorPlan(hall_depth_m=3.5, hall_half_width_m=3.0, corridor_x_m=-2.4, corridor_length_m=3.0),
    )
    return Building(
        config=office.config, floors=floors, T_world_E=office.T_world_E, buttons=office.buttons
    )


def random_building(rng: np.random.Generator, *, n_floors: int = 2) -> Building:
    """A randomised building: elevator pose, door and car size, corridor shapes, button layout and shapes."""
    gap = rng.uniform(0.9, 1.2)
    config = BuildingConfig(
        n_floors=n_floors,
        gap_width_m=gap,
        door_recess_m=rng.uniform(0.12, 0.25),
        car_depth_m=rng.uniform(1.4, 2.0),
        car_width_m=rng.uniform(max(1.4, gap + 0.3), 2.0),
        open_delay_s=rng.uniform(2.0, 6.0),
        hold_open_s=rng.uniform(10.0, 15.0),
    )
    floors = []
    for _ in range(n_floors):
        D, H = rng.uniform(3.0, 5.0), rng.uniform(2.8, 4.5)
        wc = rng.uniform(1.6, 2.4)
        c0 = rng.uniform(-D + 0.1, -wc - 0.3) if -D + 0.1 < -wc - 0.3 else -D + 0.1
        turn = rng.uniform(3.0, 6.0) if rng.random() < 0.5 else 0.0
        floors.append(
            FloorPlan(
                hall_depth_m=D,
                hall_half_width_m=H,
                corridor_x_m=c0,
                corridor_width_m=wc,
                corridor_length_m=rng.uniform(max(4.0, wc + 1.0), 9.0),
                turn_length_m=turn,
            )
        )
    side = int(rng.choice([-1, 1]))
    shape = str(rng.choice(["circle", "rect"]))
    size = rng.uniform(0.045, 0.08)
    height = rng.uniform(0.95, 1.2)
    buttons: list[Button] = []
    for f in range(1, n_floors + 1):
        buttons += _hall_buttons(config, f, side, height, shape, size)
    car_shape = str(rng.choice(["circle", "rect"]))
    car_size = rng.uniform(0.04, 0.06)
    buttons += _car_buttons(
        config,
        int(rng.choice([-1, 1])),
        car_shape,
        car_size,
        config.door_recess_m + rng.uniform(0.25, 0.45),
        rng.uniform(1.1, 1.3),
        int(rng.integers(1, 3)),
    )
    T = np.array([rng.uniform(-20, 20), rng.uniform(-20, 20), rng.uniform(-np.pi, np.pi)])
    return Building(
        config=config,
        floors=tuple(floors),
        T_world_E=T,
        buttons=tuple(buttons),
        panel_side=side,
        wall_grey=int(rng.integers(140, 210)),
    )
