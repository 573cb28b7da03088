"""Interfaces between the teaching engine and what teaches, answers and acts (Iwase, Miura & Shirai).

The task model (:mod:`visnav.teaching.model`) names *knowledge pieces*; each piece has a *kind*. The
engine (:mod:`visnav.teaching.engine`) finds the missing pieces, and for each one calls the
:class:`TeachingProcedure` registered for its kind, which talks to the :class:`User` and uses the robot's
sensors; it returns a :class:`TaughtPiece` (stored with its provenance) or a :class:`Rejection` (the
engine re-asks, telling the user the reason). Primitives of the task (free movement, guarded movement,
hand motion, sensing skill; paper section "Task Model") are run by a :class:`PrimitiveExecutor`.

This module is the contract: it imports nothing from the simulator. The simulated building wires a
world to the robot through objects that satisfy these protocols.

Knowledge piece kinds and their ``value`` (JSON-serialisable: dicts, lists, numbers, strings)
--------------------------------------------------------------------------------------------
Frames: ``"map:<floor>"`` is the robot's map (odometry) frame on a floor, fixed at the start of a run on
that floor; ``"elevator"`` is the elevator frame of the paper (Fig. 8): origin at the centre of the wall
gap in front of the door, x axis perpendicular to the wall pointing into the car, y along the wall, z up;
the car stands rigidly in front of the door, so positions inside the car are in the elevator frame too
(x > 0). Poses are ``[x_m, y_m, theta_rad]``; points ``[x_m, y_m]`` or ``[x_m, y_m, z_m]``.

``route``                 (taught by guiding) ``{"frame": str, "waypoints_xy_m": [[x, y], ...],
                          "person_xy_m": [[x, y], ...]}``: the memorised trace of the guided movement
                          (paper "Route Teaching"), and the person's (LED device's) track for Fig. 6.
``elevator_pose``         (taught by pointing + laser fit) ``{"frame": "map:<floor>",
                          "pose": [x, y, theta], "gap_width_m": w, "residual_m": r}``.
``button_pose_and_view``  (pointing + image search + confirmation) ``{"frame": "elevator",
                          "xyz_m": [x, y, z], "normal_rad": a, "shape": "circle"|"rect", "size_m": s,
                          "template": [[0..255, ...], ...]}`` (grey view template, rows x cols);
                          ``normal_rad`` is the direction the button faces, out of its wall (default pi:
                          a hall button faces -x).
``panel_pose_and_view``   the same for the destination-floor button on the panel inside the car
                          (``"frame": "elevator"``, x > 0; ``normal_rad`` e.g. +-pi/2 on a side wall).
``approach_pose``         (derived, no query) ``{"frame": "elevator", "pose": [x, y, theta]}``: where
                          the base stands so that the arm reaches the button (robot model's arm reach).
``wait_pose``             (derived, no query) ``{"frame": "elevator", "pose": [x, y, theta]}``: in front of
                          the door, out of the way, where the robot waits for the door to open.
``quantity``              (asked as a number) ``{"value": v, "unit": str}``: a number the model asks for, with
                          its unit and range in the piece's params (``unit``, ``min``, ``max``).
``model``                 a value given in the task model file itself (robot model, object models).

A kind not listed may be added by registering a procedure for it; the engine only needs the registry.
"""

from __future__ import annotations

import datetime as _dt
from collections.abc import Callable, Iterator, Mapping
from dataclasses import dataclass, field
from typing import Any, Protocol, runtime_checkable

from visnav.errors import ConfigError

# ---- knowledge piece kinds ----------------------------------------------------------------------------
ROUTE = "route"
ELEVATOR_POSE = "elevator_pose"
BUTTON_POSE_AND_VIEW = "button_pose_and_view"
PANEL_POSE_AND_VIEW = "panel_pose_and_view"
APPROACH_POSE = "approach_pose"
WAIT_POSE = "wait_pose"
QUANTITY = "quantity"
MODEL = "model"
KINDS = (
    ROUTE, ELEVATOR_POSE, BUTTON_POSE_AND_VIEW, PANEL_POSE_AND_VIEW, APPROACH_POSE, WAIT_POSE, QUANTITY, MODEL
)

# ---- primitive types (paper section "Task Model": movements, hand motions, sensing skills) ------------
FREE_MOVEMENT = "free_movement"
GUARDED_MOVEMENT = "guarded_movement"
HAND_MOTION = "hand_motion"
SENSING_SKILL = "sensing_skill"
PRIMITIVE_TYPES = (FREE_MOVEMENT, GUARDED_MOVEMENT, HAND_MOTION, SENSING_SKILL)

# ---- query kinds a User answers ----------------------------------------------------------------------
GUIDE = "guide"  # "please walk ahead with the LED device to ..."; the answer may carry the path walked
POINT_AREA = "point_area"  # "where is the elevator / the button?"; the answer is a rough area
CONFIRM = "confirm"  # "is this the button?" (a candidate shown); the answer is yes/no
YES_NO = "yes_no"  # any other yes/no question
NUMBER = "number"  # "how far ...?": a number with its unit, in the range the payload gives
QUERY_KINDS = (GUIDE, POINT_AREA, CONFIRM, YES_NO, NUMBER)


def utc_now() -> str:
    """The current time as an ISO-8601 UTC string (seconds), as stored in provenance."""
    return _dt.datetime.now(_dt.UTC).replace(microsecond=0).isoformat()


@dataclass(frozen=True)
class Provenance:
    """How a piece of knowledge came to be.

    Attributes
    ----------
    when : str
        ISO-8601 UTC time it was taught or derived (:func:`utc_now`).
    how : str
        The procedure, e.g. ``"guiding+led_tracking"``, ``"pointing+laser_fit"``, ``"derived:approach_pose"``,
        ``"given"`` (written in the model file), ``"imported:<bundle>"``.
    evidence : dict
        JSON-serialisable measurements backing it (fit residual, match score, number of points, ...).
    confidence : float
        In [0, 1]; 1 for given values.
    """

    when: str
    how: str
    evidence: Mapping[str, Any] = field(default_factory=dict)
    confidence: float = 1.0

    def __post_init__(self) -> None:
        if not 0.0 <= float(self.confidence) <= 1.0:
            raise ConfigError(f"confidence ({self.confidence!r}) must be in [0, 1]")


@dataclass(frozen=True)
class TaughtPiece:
    """A piece of knowledge with its value and provenance (one row of the knowledge store).

    ``name`` is the piece's name in the task model (e.g. ``"call_button_f1"``), ``kind`` one of the kinds
    above, ``value`` JSON-serialisable (see the module docstring for each kind's fields).
    """

    name: str
    kind: str
    value: Any
    provenance: Provenance


KnowledgePiece = TaughtPiece


@dataclass(frozen=True)
class Rejection:
    """A teaching attempt that did not produce usable knowledge; falsy. The engine re-asks with ``reason``.

    Examples: no two parallel lines with a door-sized gap in the pointed area; the user answered "no" to
    every button candidate; the pushed button did not light.
    """

    name: str
    reason: str
    evidence: Mapping[str, Any] = field(default_factory=dict)

    def __bool__(self) -> bool:
        return False


TeachResult = TaughtPiece | Rejection


@dataclass(frozen=True)
class PrimitiveCall:
    """One primitive of the task to execute.

    Attributes
    ----------
    path : str
        The node's path in the task tree, e.g. ``"take_elevator/call/push"``.
    primitive : str
        One of :data:`PRIMITIVE_TYPES`.
    action : str
        What to do, e.g. ``"follow_route"``, ``"approach"``, ``"push_button"``, ``"verify_button_lit"``,
        ``"wait_door_open"``, ``"enter_car"``, ``"exit_car"``, ``"localize_elevator"``, ``"verify_arrival"``.
    params : dict
        The node's parameters after fragment substitution (e.g. ``{"floor": 2}``).
    knowledge : Mapping[str, TaughtPiece]
        The pieces the primitive needs, keyed by their role in the model (e.g. ``"route"``, ``"elevator"``,
        ``"button"``, ``"target"``); all present when the executor is called.
    """

    path: str
    primitive: str
    action: str
    params: Mapping[str, Any] = field(default_factory=dict)
    knowledge: Mapping[str, TaughtPiece] = field(default_factory=dict)


@dataclass(frozen=True)
class Outcome:
    """Result of executing a primitive; falsy on failure, with the reason.

    ``blame`` names roles (keys of :attr:`PrimitiveCall.knowledge`) whose knowledge the failure points
    at (e.g. ``("button",)`` when the pushed button did not light): the engine forgets those pieces and
    re-teaches them (bounded re-asks). ``duration_s`` is the simulated/real time the primitive took.
    """

    success: bool
    reason: str = ""
    duration_s: float = 0.0
    evidence: Mapping[str, Any] = field(default_factory=dict)
    blame: tuple[str, ...] = ()

    def __bool__(self) -> bool:
        return bool(self.success)


@dataclass(frozen=True)
class Query:
    """A question to the user.

    ``kind`` is one of :data:`QUERY_KINDS`; ``piece`` the knowledge piece being taught (scripted answers
    are looked up by it); ``prompt`` the sentence the robot says; ``payload`` what the user needs to answer
    (a candidate's image and box for CONFIRM, the expected frame for POINT_AREA, ...).
    """

    kind: str
    piece: str
    prompt: str
    payload: Mapping[str, Any] = field(default_factory=dict)


@dataclass(frozen=True)
class Answer:
    """The user's answer to a :class:`Query`; fields not relevant to the query kind stay ``None``.

    POINT_AREA: ``point_xy_m`` (+ ``height_m`` for a button on a wall) and ``radius_m`` in ``frame``
    (``"map"`` = the robot's map frame of the current floor, ``"robot"``, ``"elevator"``, ``"car"``), or
    ``bbox_px`` = (row0, col0, row1, col1) of an area in the camera image shown in the query, or
    ``pixel_uv`` = (u, v) [px] clicked in the pinhole image taken with the pan unit at ``view_yaw_rad`` (a
    viewing ray: the robot takes the range along it from its laser), or ``gesture=True``: the person is
    pointing with the LED device now, for the robot's cameras to see.
    GUIDE: ``path_xy_m``, the path the person walks (in ``frame``); ``None`` if the robot observes it live.
    CONFIRM / YES_NO: ``yes``; a CONFIRM answered ``yes=False`` with ``pixel_uv`` is a correction: "no, this
    one" (the robot searches again at that pixel of the same view).
    NUMBER: ``number`` in the unit of the query's payload.
    """

    kind: str
    point_xy_m: tuple[float, float] | None = None
    height_m: float | None = None
    radius_m: float | None = None
    frame: str = "map"
    bbox_px: tuple[int, int, int, int] | None = None
    path_xy_m: tuple[tuple[float, float], ...] | None = None
    yes: bool | None = None
    text: str = ""
    pixel_uv: tuple[float, float] | None = None
    view_yaw_rad: float | None = None
    gesture: bool = False
    number: float | None = None


class NoAnswer(ConfigError):
    """Raised by a :class:`User` that cannot or will not answer (a script ran out, the person gave up).

    The engine ends the teaching of that piece with this reason (the run fails, the folder is written)."""


@runtime_checkable
class User(Protocol):
    """Whoever answers queries: the terminal dialogue, a scripted-answers file, a GUI, a simulated user."""

    def answer(self, query: Query) -> Answer:
        """Answer one query (block until answered); raise :class:`NoAnswer` to decline."""
        ...


@runtime_checkable
class PrimitiveExecutor(Protocol):
    """Runs primitives on the robot (real or simulated)."""

    def begin_run(self) -> None:
        """Called once before autonomous execution starts (after up-front teaching in the eager strategy):
        the robot is at the task's start (a simulator puts it back at its start pose)."""
        ...

    def execute(self, call: PrimitiveCall) -> Outcome:
        """Execute one primitive with the knowledge in ``call``; never raises for a physical failure."""
        ...


Say = Callable[[str], None]


@dataclass
class TeachingContext:
    """What a teaching procedure may use.

    Attributes
    ----------
    user : User
        Asks the person; every query should go through :meth:`ask` so that it is recorded.
    robot : object
        The robot-side handle of the implementation (sensors, motion); the engine passes it unchanged.
    knowledge : Mapping[str, TaughtPiece]
        Every piece known so far (given, taught, derived), by name.
    robot_model : Mapping[str, Any]
        The task model's robot model (base size, arm reach, sensors and their poses).
    object_models : Mapping[str, Any]
        The task model's object models by name (geometric and photometric properties).
    say : callable
        Records a robot utterance in the transcript.
    ask : callable
        ``ask(query) -> Answer``: forwards to ``user`` and records both in the transcript.
    """

    user: User
    robot: Any
    knowledge: Mapping[str, TaughtPiece]
    robot_model: Mapping[str, Any]
    object_models: Mapping[str, Any]
    say: Say
    ask: Callable[[Query], Answer]


@dataclass(frozen=True)
class TeachingRequest:
    """What the engine asks a procedure to teach.

    Attributes
    ----------
    name, kind : str
        The piece's name and kind in the task model.
    params : dict
        The piece's parameters from the model (e.g. ``{"floor": 1, "object": "call_button"}``).
    dependencies : Mapping[str, TaughtPiece]
        The pieces it depends on, by role (e.g. a button needs ``{"elevator": <elevator_pose piece>}``).
    site : PrimitiveCall or None
        The primitive that first needs the piece (lazy: the robot is there; eager: the person takes the robot
        there before teaching, e.g. to the elevator hall for the elevator's pose).
    attempt : int
        1 for the first ask, 2 for the first re-ask, ...
    previous_rejection : str or None
        Why the previous attempt was rejected (to tell the user).
    """

    name: str
    kind: str
    params: Mapping[str, Any] = field(default_factory=dict)
    dependencies: Mapping[str, TaughtPiece] = field(default_factory=dict)
    site: PrimitiveCall | None = None
    attempt: int = 1
    previous_rejection: str | None = None


@runtime_checkable
class TeachingProcedure(Protocol):
    """Obtains one kind of knowledge piece (paper: "each missing piece needs its teaching procedure").

    ``asks_user`` is False for derivations computed by the robot alone (they cost no query).
    """

    kind: str
    asks_user: bool

    def teach(self, request: TeachingRequest, context: TeachingContext) -> TeachResult:
        """Teach the piece; return it, or a :class:`Rejection` with the reason (never raise for a wrong
        answer)."""
        ...


class ProcedureRegistry:
    """Maps a knowledge-piece kind to the procedure that teaches (or derives) it."""

    def __init__(self, procedures: Mapping[str, TeachingProcedure] | None = None) -> None:
        self._procedures: dict[str, TeachingProcedure] = {}
        for procedure in (procedures or {}).values():
            self.register(procedure)

    def register(self, procedure: TeachingProcedure, *, replace: bool = False) -> None:
        """Register ``procedure`` for ``procedure.kind``; a second one for a kind needs ``replace=True``."""
        kind = getattr(procedure, "kind", None)
        if not isinstance(kind, str) or not kind:
            raise ConfigError(f"procedure {procedure!r} has no 'kind' string")
        if kind in self._procedures and not replace:
            raise ConfigError(f"a procedure for kind {kind!r} is already registered")
        self._procedures[kind] = procedure

    def get(self, kind: str) -> TeachingProcedure:
        """The procedure for ``kind``; :class:`ConfigError` naming the known kinds if there is none."""
        try:
            return self._procedures[kind]
        except KeyError:
            known = ", ".join(sorted(self._procedures)) or "none"
            message = f"no teaching procedure registered for kind {kind!r} (registered: {known})"
            raise ConfigError(message) from None

    def __contains__(self, kind: object) -> bool:
        return kind in self._procedures

    def __iter__(self) -> Iterator[str]:
        return iter(sorted(self._procedures))

    def kinds(self) -> list[str]:
        return sorted(self._procedures)

    def derivable(self, kind: str) -> bool:
        """True if the procedure for ``kind`` exists and asks no user (a derivation)."""
        procedure = self._procedures.get(kind)
        return procedure is not None and not getattr(procedure, "asks_user", True)
