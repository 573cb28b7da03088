"""``visnav teach elevator``: teach the take-an-elevator task in the simulated building, then check that
the robot goes from a start on floor 1 to a goal on floor 2 by itself (Iwase, Miura & Shirai).

One run (:func:`teach_elevator`): the engine runs the task model with the chosen strategy, asking the user
(a scripted-answers file, the terminal, or the simulated user) for each missing piece; the taught pieces
are committed to the knowledge store; a second run from the start with the stored knowledge must ask
nothing. Trials (:func:`run_trials`): randomised buildings (elevator pose, door and car size, corridor
shape, button layout, pointing error), the simulated user; success = both runs reach the goal and the
second asks nothing; every failure is explained.

Ground truth (where the robot really is) is read only here, to score the runs.
"""

from __future__ import annotations

import time
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, cast

import numpy as np

from visnav.errors import ConfigError
from visnav.eval import Report
from visnav.io import atomic_write_text, save_json
from visnav.pipelines.odometry import StageCallback, ignore_stage
from visnav.teaching.analysis import analyse
from visnav.teaching.dialogue import ScriptedUser, TerminalUser
from visnav.teaching.engine import RunResult, TeachingEngine, Transcript, default_registry
from visnav.teaching.model import TaskModel, load_task_model
from visnav.teaching.procedures import ELEVATOR_POSE, GUIDE, ROUTE, Answer, Query, User
from visnav.teaching.store import KnowledgeStore, save_bundle

if TYPE_CHECKING:
    from visnav.maps.elevator_fit import ElevatorFit

WORLDS = ("office", "random", "small")
GOAL_TOLERANCE_M = 1.0


# ---- users in the simulated building -----------------------------------------------------------------------
class SimPersonUser:
    """A scripted or terminal user in the simulated building: a GUIDE answer makes the simulated person
    walk (the path given, in the map frame = the floor's world frame at the start, or else the corridor as
    the simulated user walks it); every other query goes to ``inner``."""

    def __init__(self, inner: User, world: Any) -> None:
        self.inner = inner
        self.world = world

    def answer(self, query: Query) -> Answer:
        answer = self.inner.answer(query)
        if query.kind != GUIDE:
            return answer
        if answer.path_xy_m:
            self.world.sim.start_guide(np.asarray(answer.path_xy_m, dtype=float))
            return answer
        walked = self.world.user.answer(query)
        return Answer(kind=GUIDE, text=answer.text or walked.text)


class CountingUser:
    """Counts the queries that reach ``inner`` (the second run must ask none)."""

    def __init__(self, inner: User) -> None:
        self.inner = inner
        self.queries: list[Query] = []

    def answer(self, query: Query) -> Answer:
        self.queries.append(query)
        return self.inner.answer(query)


class TrackKeeper:
    """Wraps the executor: keeps the simulator's true tracks from before each ``begin_run`` (which puts the
    robot back at the start and clears them), so the figures show the teaching in the eager strategy too."""

    def __init__(self, executor: Any, sim: Any) -> None:
        self.executor = executor
        self.sim = sim
        self.true: list[np.ndarray] = []
        self.person: list[np.ndarray] = []

    def begin_run(self) -> None:
        self.keep()
        self.executor.begin_run()

    def execute(self, call: Any) -> Any:
        return self.executor.execute(call)

    def keep(self) -> None:
        self.true.append(np.asarray(self.sim.true_track, dtype=float).reshape(-1, 5))
        self.person.append(np.asarray(self.sim.person_track, dtype=float).reshape(-1, 3))

    def tracks(self) -> tuple[np.ndarray, np.ndarray]:
        """Everything kept so far plus the current tracks, in time order."""
        self.keep()
        true, person = np.vstack(self.true), np.vstack(self.person)
        self.true, self.person = [], []
        return true[np.argsort(true[:, 0], kind="stable")], person[np.argsort(person[:, 0], kind="stable")]


class TimedProcedure:
    """Wraps a teaching procedure to record when (simulated time) each piece was taught, for the figures."""

    def __init__(self, procedure: Any, clock: Any, log: dict[str, list[tuple[float, float]]]) -> None:
        self.procedure = procedure
        self.kind = procedure.kind
        self.asks_user = getattr(procedure, "asks_user", True)
        self.clock = clock
        self.log = log

    def teach(self, request: Any, context: Any) -> Any:
        t0 = self.clock()
        result = self.procedure.teach(request, context)
        self.log.setdefault(request.name, []).append((t0, self.clock()))
        return result


# ---- one building ------------------------------------------------------------------------------------------
@dataclass
class SessionResult:
    """Both runs in one building."""

    first: RunResult
    second: RunResult
    first_goal: dict[str, Any]
    second_goal: dict[str, Any]
    second_run_queries: int  # teaching attempts that asked the user in the second run (re-asks included)
    transcript: Transcript
    store: KnowledgeStore
    world: Any
    teach_times: dict[str, list[tuple[float, float]]] = field(default_factory=dict)
    tracks: dict[str, np.ndarray] = field(default_factory=dict)
    wall_time_s: float = 0.0

    @property
    def success(self) -> bool:
        return bool(
            self.first.success
            and self.second.success
            and self.first_goal["reached"]
            and self.second_goal["reached"]
            and self.second_run_queries == 0
        )

    def explain(self) -> str:
        """Why the session failed ('' if it did not)."""
        if self.success:
            return ""
        for label, run, goal in (
            ("first run", self.first, self.first_goal),
            ("second run", self.second, self.second_goal),
        ):
            if not run.success:
                return f"{label}: {run.reason}"
            if not goal["reached"]:
                return (
                    f"{label}: ended {goal['distance_m']:.2f} m from the goal on floor {goal['floor']} "
                    f"(the robot believed it had arrived)"
                )
        asked = sorted({q.piece for q in self.second.queries})
        why = "; ".join(self.second.failures[:2]) or "pieces missing after the first run"
        pieces = ", ".join(asked)
        return f"the second run asked {self.second_run_queries} queries (re-taught {pieces} after: {why})"


def scope_for(world: str, seed: int) -> str:
    """The knowledge-store scope of a building: ``office``, or ``random-<seed>``."""
    return world if world == "office" else f"{world}-{seed}"


def goal_check(world: Any, goal_xy: np.ndarray | None = None) -> dict[str, Any]:
    """Ground truth: is the robot on floor 2 within ``GOAL_TOLERANCE_M`` of the goal?

    ``goal_xy`` is the taught destination (where the person led the robot, world frame); default: the
    building's goal at the far end of the floor-2 corridor.
    """
    sim, b = world.sim, world.building
    goal = np.asarray(goal_xy if goal_xy is not None else b.goal_xy_world(2), dtype=float)
    dist = float(np.hypot(*(sim.pose[:2] - goal)))
    return {
        "reached": bool(sim.floor == 2 and dist <= GOAL_TOLERANCE_M),
        "floor": int(sim.floor),
        "distance_m": dist,
        "final_xy_m": sim.pose[:2].tolist(),
        "goal_xy_m": goal.tolist(),
    }


def taught_destination(
    model: TaskModel, times: Mapping[str, list[tuple[float, float]]], true_track: np.ndarray
) -> np.ndarray | None:
    """Where the robot truly stood when the route of the task's last free movement was taught (the goal
    the person showed it), world frame; ``None`` if that route was not taught in this run."""
    last = next((s for s in reversed(model.steps) if s.action == "follow_route"), None)
    if last is None or last.needs.get("route") not in times or true_track.size == 0:
        return None
    t_end = times[str(last.needs["route"])][-1][1]
    # the first row at t_end: a begin_run at that instant (eager) puts the robot back at the start after it
    i = min(int(np.searchsorted(true_track[:, 0], t_end - 1e-9, side="left")), true_track.shape[0] - 1)
    return true_track[i, 2:4].copy()


def build_world(
    world: str,
    rng: np.random.Generator,
    *,
    pointing_error_m: float = 0.1,
    wrong_answers: Mapping[str, list[str]] | None = None,
    check_arrival: bool = True,
    reopen_probability: float = 0.0,
) -> Any:
    """The simulated building ``world`` (``office``, ``small`` or ``random``) with its robot, user and
    executor (``check_arrival``, ``reopen_probability``: see
    :func:`~visnav.pipelines.elevator_world.make_world`)."""
    from visnav.pipelines.elevator_world import make_world
    from visnav.sim.building import office_building, random_building, small_building

    if world == "office":
        building = office_building()
    elif world == "small":
        building = small_building()
    elif world == "random":
        building = random_building(rng)
    else:
        raise ConfigError(f"--world ({world!r}) must be one of: {', '.join(WORLDS)}")
    if not 0.0 <= reopen_probability <= 1.0:
        raise ConfigError(f"--reopen-probability ({reopen_probability!r}) must be in [0, 1]")
    return make_world(
        building,
        rng,
        pointing_error_m=pointing_error_m,
        wrong_answers=wrong_answers,
        check_arrival=check_arrival,
        reopen_probability=reopen_probability,
    )


def sensing_figures(world: Any) -> dict[str, Any]:
    """What the robot sensed against the truth: its floor-display readings (each compared with what the
    display showed; a wrong or unreadable reading is an error) and the error of every pointing gesture
    it perceived [m]."""
    readings = list(world.executor.floor_readings)
    wrong = sum(1 for r in readings if r["read"] is not None and r["read"] != r["shown"])
    unreadable = sum(1 for r in readings if r["read"] is None)
    return {
        "floor_readings": len(readings),
        "floor_readings_wrong": wrong,
        "floor_readings_unreadable": unreadable,
        "pointing_errors_m": [round(e, 4) for e in world.user.pointing_errors_m],
    }


def _error_stats(errors: list[float]) -> dict[str, Any]:
    e = np.asarray(errors, dtype=float)
    if e.size == 0:
        return {"n": 0, "median": None, "p95": None, "max": None}
    return {
        "n": int(e.size),
        "median": float(np.median(e)),
        "p95": float(np.percentile(e, 95)),
        "max": float(e.max()),
    }


def _reading_rate(wrong: int, unreadable: int, n: int) -> float | None:
    return (wrong + unreadable) / n if n else None


def run_session(
    world: Any,
    model: TaskModel,
    *,
    user: User | None = None,
    store: KnowledgeStore | None = None,
    scope: str = "office",
    strategy: str = "lazy",
    max_attempts: int = 3,
    transcript: Transcript | None = None,
) -> SessionResult:
    """Teach (first run) and run again with the stored knowledge (second run) in one simulated building."""
    t_wall = time.perf_counter()
    store = store if store is not None else KnowledgeStore(":memory:")
    transcript = transcript if transcript is not None else Transcript()
    times: dict[str, list[tuple[float, float]]] = {}
    clock = lambda: float(world.sim.t_s)  # noqa: E731
    registry = default_registry({k: TimedProcedure(p, clock, times) for k, p in world.procedures.items()})
    first_user = user if user is not None else world.user
    transcript.add("system", "first run: teaching")
    keeper = TrackKeeper(world.executor, world.sim)
    engine = TeachingEngine(
        model,
        registry,
        user=first_user,
        executor=keeper,
        store=store,
        scope=scope,
        robot=world.robot,
        strategy=strategy,
        max_attempts=max_attempts,
        transcript=transcript,
    )
    first = engine.run()
    first_true, first_person = keeper.tracks()
    tracks = {"first_true": first_true, "first_person": first_person}
    goal_xy = taught_destination(model, times, tracks["first_true"])
    first_goal = goal_check(world, goal_xy)
    transcript.add("system", "second run: the stored knowledge only")
    counting = CountingUser(world.user)
    engine2 = TeachingEngine(
        model,
        registry,
        user=counting,
        executor=world.executor,
        store=store,
        scope=scope,
        robot=world.robot,
        strategy=strategy,
        max_attempts=max_attempts,
        transcript=transcript,
    )
    second = engine2.run()
    second_goal = goal_check(world, goal_xy)
    tracks["second_true"] = np.asarray(world.sim.true_track, dtype=float)
    return SessionResult(
        first,
        second,
        first_goal,
        second_goal,
        len(second.queries),
        transcript,
        store,
        world,
        times,
        tracks,
        time.perf_counter() - t_wall,
    )


# ---- figures -----------------------------------------------------------------------------------------------
def _route_figures(folder: Path, session: SessionResult, scope: str) -> list[tuple[Path, str]]:
    from visnav.geometry import transform_points
    from visnav.pipelines.elevator_world import plot_route

    figures = []
    current = session.store.load(scope)
    true = session.tracks["first_true"]
    person = session.tracks["first_person"]
    for name, piece in current.items():
        if piece.kind != ROUTE or name not in session.teach_times:
            continue
        t0, t1 = session.teach_times[name][-1]
        sel = (true[:, 0] >= t0) & (true[:, 0] <= t1)
        psel = (person[:, 0] >= t0) & (person[:, 0] <= t1)
        if not sel.any():
            continue
        floor = int(np.median(true[sel, 1]))
        trace = np.asarray(piece.value.get("waypoints_xy_m", []), dtype=float).reshape(-1, 2)
        if str(piece.value.get("frame", "")) == "elevator" and "elevator_f1" in current:
            trace = transform_points(np.asarray(current["elevator_f1"].value["pose"], dtype=float), trace)
        path = folder / f"route_{name}.png"
        plot_route(
            path,
            session.world.building,
            floor,
            _break_jumps(person[psel, 1:3]),
            _break_jumps(true[sel, 2:4]),
            trace,
            title=f"Route teaching by guiding: {name} (floor {floor})",
        )
        figures.append(
            (
                path,
                f"Fig. 6: {name}: the user's (LED device) and the robot's true tracks while "
                f"guiding, and the trace the robot memorised from its odometry",
            )
        )
    return figures


def _break_jumps(xy: np.ndarray, max_step_m: float = 0.5) -> np.ndarray:
    """A track with NaN rows where it jumps (the person carried the robot): the plot breaks the line."""
    if xy.shape[0] < 2:
        return xy
    jump = np.flatnonzero(np.hypot(*np.diff(xy, axis=0).T) > max_step_m) + 1
    return np.insert(xy, jump, np.nan, axis=0)


def _elevator_figure(folder: Path, session: SessionResult, scope: str) -> list[tuple[Path, str]]:
    from visnav.geometry import compose, inverse
    from visnav.maps.elevator_fit import ElevatorModel
    from visnav.pipelines.elevator_world import plot_elevator_fit

    figures = []
    for name, piece in session.store.load(scope).items():
        value = piece.value
        if piece.kind != ELEVATOR_POSE or "scan_xy_robot" not in value or "robot_pose" not in value:
            continue
        pts = np.asarray(value["scan_xy_robot"], dtype=float).reshape(-1, 2)
        T_robot_E = compose(
            inverse(np.asarray(value["robot_pose"], dtype=float)), np.asarray(value["pose"], dtype=float)
        )
        fit = ElevatorModel().fit(pts, T_robot_E[:2], 0.6)  # the stored scan, refitted for the drawing
        path = folder / f"elevator_fit_{name}.png"
        plot_elevator_fit(
            path,
            pts,
            cast("ElevatorFit | None", fit if fit else None),
            title=f"Elevator detection from the LRF data ({name})",
        )
        figures.append(
            (
                path,
                f"Fig. 8: {name}: the laser scan when the elevator was taught, the wall and door "
                f"lines, the gap and the elevator frame at its centre",
            )
        )
    return figures


# ---- the command's pipeline --------------------------------------------------------------------------------
def teach_elevator(
    folder: Path,
    *,
    world: str = "office",
    answers: Path | None = None,
    interactive: bool = False,
    strategy: str = "lazy",
    db: Path | None = None,
    seed: int = 0,
    model: str | Path = "take_elevator",
    pointing_error_m: float = 0.1,
    detection_worlds: int = 10,
    check_arrival: bool = True,
    reopen_probability: float = 0.0,
    on_stage: StageCallback = ignore_stage,
) -> dict[str, Any]:
    """Teach the take-an-elevator task in ``world`` and run it again with the stored knowledge.

    Writes into ``folder``: ``transcript.txt`` / ``transcript.json`` (the dialogue), ``knowledge.json``
    (the taught knowledge as a bundle), ``knowledge.sqlite`` (unless ``db``), ``analysis.json``,
    ``metrics.json``, ``route_*.png`` (Fig. 6), ``elevator_fit_*.png`` (Fig. 8), ``report.html``.
    Returns the metrics.
    """
    from visnav.pipelines.elevator_world import evaluate_button_detection, evaluate_elevator_detection

    on_stage("loading the task model")
    task = load_task_model(model)
    rng = np.random.default_rng(seed)
    on_stage(f"building the simulated {world}")
    w = build_world(
        world,
        rng,
        pointing_error_m=pointing_error_m,
        check_arrival=check_arrival,
        reopen_probability=reopen_probability,
    )
    scope = scope_for(world, seed)
    user: User | None = None
    if answers is not None:
        user = SimPersonUser(ScriptedUser.from_file(answers), w)
    elif interactive:
        user = SimPersonUser(TerminalUser(), w)
    store = KnowledgeStore(db if db is not None else folder / "knowledge.sqlite")
    on_stage(f"teaching ({strategy}) and running twice")
    session = run_session(w, task, user=user, store=store, scope=scope, strategy=strategy)
    on_stage("measuring elevator and button detection")
    det_rng = np.random.default_rng([seed, 1])
    elevator_det = evaluate_elevator_detection(detection_worlds, det_rng) if detection_worlds else {}
    button_det = evaluate_button_detection(detection_worlds, det_rng) if detection_worlds else {}
    on_stage("writing the run folder")
    metrics = session_metrics(session, world=world, strategy=strategy, seed=seed, answers=answers)
    metrics["elevator_detection"] = _short(elevator_det)
    metrics["button_detection"] = _short(button_det)
    _write_session(folder, session, scope, metrics, task)
    return metrics


def session_metrics(session: SessionResult, **info: Any) -> dict[str, Any]:
    first, second = session.first, session.second
    return {
        **{k: (str(v) if isinstance(v, Path) else v) for k, v in info.items()},
        "success": session.success,
        "success_rate": 1.0 if session.success else 0.0,
        "failure": session.explain(),
        "queries_asked": first.queries_asked,
        "queries_expected": first.analysis.queries_expected,
        "re_asks": first.re_asks,
        "second_run_queries": session.second_run_queries,
        "second_run_missing": second.analysis.queries_expected,
        "missing": list(first.analysis.missing),
        "derivable": list(first.analysis.derivable),
        "given": list(first.analysis.given),
        "first_run": {
            "success": first.success,
            "reason": first.reason,
            "time_to_goal_s": first.time_to_goal_s,
            "goal": session.first_goal,
            "failures": first.failures,
        },
        "second_run": {
            "success": second.success,
            "reason": second.reason,
            "time_to_goal_s": second.time_to_goal_s,
            "goal": session.second_goal,
            "failures": second.failures,
        },
        "time_to_goal_s": second.time_to_goal_s,
        "wall_time_s": session.wall_time_s,
        **_sensing_metrics(sensing_figures(session.world)),
    }


def _sensing_metrics(f: Mapping[str, Any]) -> dict[str, Any]:
    return {
        "floor_readings": f["floor_readings"],
        "floor_readings_wrong": f["floor_readings_wrong"],
        "floor_readings_unreadable": f["floor_readings_unreadable"],
        "floor_reading_error_rate": _reading_rate(
            f["floor_readings_wrong"], f["floor_readings_unreadable"], f["floor_readings"]
        ),
        "pointing_error_m": _error_stats(list(f["pointing_errors_m"])),
    }


def _short(det: Mapping[str, Any]) -> dict[str, Any]:
    return {k: v for k, v in det.items() if k != "failures"} | (
        {"failures": list(det["failures"])[:10]} if det.get("failures") else {}
    )


def _write_session(
    folder: Path, session: SessionResult, scope: str, metrics: dict[str, Any], task: TaskModel
) -> Report:
    folder.mkdir(parents=True, exist_ok=True)
    atomic_write_text(folder / "transcript.txt", session.transcript.to_text())
    save_json(folder / "transcript.json", session.transcript.to_list())
    save_bundle(folder / "knowledge.json", session.store.export_bundle(scope))
    save_json(folder / "analysis.json", session.first.to_dict())
    save_json(folder / "metrics.json", metrics)
    _write_tracks(folder, session)
    figures = _route_figures(folder, session, scope) + _elevator_figure(folder, session, scope)
    report = Report(f"visnav teach elevator: {metrics.get('world', '')}")
    add_session_section(report, folder, session, metrics, task, figures)
    report.write(folder / "report.html")
    return report


def _write_tracks(folder: Path, session: SessionResult) -> None:
    """The robot's true path of each run as TUM (``trajectory_true_run1.tum``, ``..._run2.tum``; the
    building's world frame, all floors in one plane): what ``--log`` shows in a viewer."""
    from visnav.eval.tum import write_tum
    from visnav.trajectory import Trajectory

    for run, key in ((1, "first_true"), (2, "second_true")):
        track = np.asarray(session.tracks.get(key, np.empty((0, 5))), dtype=float).reshape(-1, 5)
        if track.shape[0] < 2:
            continue
        keep = np.concatenate([[True], np.diff(track[:, 0]) > 0])
        write_tum(folder / f"trajectory_true_run{run}.tum", Trajectory(track[keep, 0], track[keep, 2:5]))


def add_session_section(
    report: Report,
    folder: Path,
    session: SessionResult,
    metrics: Mapping[str, Any],
    task: TaskModel,
    figures: list[tuple[Path, str]],
    title: str = "Teaching a mobile robot to take elevators",
) -> None:
    report.add_section(
        title,
        (
            "The robot examines the take-an-elevator task model (Iwase, Miura & Shirai, Fig. 2), asks only "
            "for the missing pieces of knowledge, learns them by guiding (route), pointing + laser fit "
            "(elevator) and pointing + image search + confirmation (buttons), then goes from floor 1 to the "
            "goal on floor 2. "
            "A second run with the stored knowledge must ask nothing."
        ),
    )
    keys = ("success", "queries_expected", "queries_asked", "re_asks", "second_run_queries", "time_to_goal_s")
    report.add_metrics({k: metrics[k] for k in keys if k in metrics}, caption="first and second run")
    report.add_table(
        ["piece", "status"],
        [(n, "missing (asked)") for n in session.first.analysis.missing]
        + [(n, "derived") for n in session.first.analysis.derivable]
        + [(n, "given in the model") for n in session.first.analysis.given],
    )
    report.add_table(
        ["piece", "attempt", "accepted", "reason", "phase"],
        [(q.piece, q.attempt, q.accepted, q.reason, q.phase) for q in session.first.queries],
    )
    report.add_text("Task structure:\n" + task.describe())
    lines = session.transcript.to_text().splitlines()
    excerpt = [line.split("] ", 1)[-1] for line in lines[:40]]
    more = "\n..." if len(lines) > 40 else ""
    report.add_text("Dialogue (first run, beginning):\n" + "\n".join(excerpt) + more)
    for key in ("elevator_detection", "button_detection"):
        det = metrics.get(key) or {}
        if det:
            report.add_metrics({k: v for k, v in det.items() if not isinstance(v, list)}, caption=key)
    for path, caption in figures:
        report.add_image(path.relative_to(folder) if path.is_relative_to(folder) else path, caption)


# ---- trials ------------------------------------------------------------------------------------------------
def run_trial(
    k: int,
    *,
    seed: int = 0,
    strategy: str = "lazy",
    pointing_error_range_m: tuple[float, float] = (0.05, 0.2),
    model: str | Path = "take_elevator",
    max_attempts: int = 3,
    check_arrival: bool = True,
    reopen_probability: float = 0.2,
) -> dict[str, Any]:
    """Trial ``k``: a random building and pointing error drawn from ``default_rng([seed, k])``, taught by
    the simulated user, run twice. Returns one row of ``trials.json``."""
    task = load_task_model(model)
    rng = np.random.default_rng([seed, k])
    pointing = float(rng.uniform(*pointing_error_range_m))
    w = build_world(
        "random",
        rng,
        pointing_error_m=pointing,
        check_arrival=check_arrival,
        reopen_probability=reopen_probability,
    )
    b = w.building
    try:
        session = run_session(w, task, strategy=strategy, scope=f"trial-{k}", max_attempts=max_attempts)
    except Exception as exc:  # a crash in one building is that trial's failure, explained, not the batch's
        return _crashed_row(k, pointing, b, exc, analyse(task).queries_expected)
    return {
        "trial": k,
        "success": session.success,
        "failure": session.explain(),
        "pointing_error_m": pointing,
        "queries_asked": session.first.queries_asked,
        "queries_expected": session.first.analysis.queries_expected,
        "re_asks": session.first.re_asks,
        "second_run_queries": session.second_run_queries,
        "time_to_goal_s": session.second.time_to_goal_s,
        "first_run_time_s": session.first.time_to_goal_s,
        "wall_time_s": session.wall_time_s,
        "building": {
            "T_world_E": b.T_world_E.tolist(),
            "gap_width_m": b.config.gap_width_m,
            "turns": [bool(f.turn_length_m > 0) for f in b.floors],
            "hall_button_shape": b.hall_buttons(1)[0].shape,
            "car_button_shape": b.car_buttons()[0].shape,
        },
        "first_failures": session.first.failures,
        "second_failures": session.second.failures,
        **sensing_figures(w),
    }


def _crashed_row(k: int, pointing: float, building: Any, exc: BaseException, expected: int) -> dict[str, Any]:
    import traceback

    frame = traceback.extract_tb(exc.__traceback__)[-1]
    where = f"{Path(frame.filename).name}:{frame.lineno} in {frame.name}"
    return {
        "trial": k,
        "success": False,
        "failure": f"crashed: {type(exc).__name__}: {exc} ({where})",
        "pointing_error_m": pointing,
        "queries_asked": 0,
        "queries_expected": expected,
        "re_asks": 0,
        "second_run_queries": 0,
        "time_to_goal_s": 0.0,
        "first_run_time_s": 0.0,
        "wall_time_s": 0.0,
        "building": {"T_world_E": building.T_world_E.tolist()},
        "first_failures": [],
        "second_failures": [],
        "floor_readings": 0,
        "floor_readings_wrong": 0,
        "floor_readings_unreadable": 0,
        "pointing_errors_m": [],
    }


def run_trials(
    folder: Path,
    *,
    n_trials: int = 50,
    seed: int = 0,
    strategy: str = "lazy",
    pointing_error_range_m: tuple[float, float] = (0.05, 0.2),
    model: str | Path = "take_elevator",
    detection_worlds: int | None = None,
    max_attempts: int = 3,
    jobs: int = 1,
    check_arrival: bool = True,
    reopen_probability: float = 0.2,
    on_stage: StageCallback = ignore_stage,
) -> dict[str, Any]:
    """``n_trials`` randomised buildings (:func:`run_trial`), ``jobs`` processes at a time.

    Writes ``trials.json`` (one row per trial), ``metrics.json`` and ``report.html``. Returns the metrics:
    ``success_rate``, time to goal, queries asked/expected, ``second_run_queries`` and every failure with
    its explanation; ``elevator_detection`` / ``button_detection`` on ``detection_worlds`` (default
    ``n_trials``) further randomised buildings. The result does not depend on ``jobs``.
    """
    from visnav.pipelines.elevator_world import evaluate_button_detection, evaluate_elevator_detection

    if n_trials < 1:
        raise ConfigError(f"--trials ({n_trials}) must be >= 1")
    if jobs < 1:
        raise ConfigError(f"--jobs ({jobs}) must be >= 1")
    load_task_model(model)  # a malformed model fails here, once
    options: dict[str, Any] = {
        "seed": seed,
        "strategy": strategy,
        "pointing_error_range_m": pointing_error_range_m,
        "model": model,
        "max_attempts": max_attempts,
        "check_arrival": check_arrival,
        "reopen_probability": reopen_probability,
    }
    if not 0.0 <= reopen_probability <= 1.0:
        raise ConfigError(f"--reopen-probability ({reopen_probability!r}) must be in [0, 1]")
    rows: list[dict[str, Any]] = []
    if jobs == 1:
        for k in range(n_trials):
            on_stage(f"trial {k + 1}/{n_trials}")
            rows.append(run_trial(k, **options))
    else:
        from concurrent.futures import ProcessPoolExecutor, as_completed

        with ProcessPoolExecutor(max_workers=jobs) as pool:
            futures = [pool.submit(run_trial, k, **options) for k in range(n_trials)]
            for i, future in enumerate(as_completed(futures)):
                on_stage(f"trial {i + 1}/{n_trials}")
                rows.append(future.result())
        rows.sort(key=lambda r: r["trial"])
    on_stage("measuring elevator and button detection")
    n_det = n_trials if detection_worlds is None else detection_worlds
    det_rng = np.random.default_rng([seed, 10_000])
    metrics = trials_metrics(
        rows,
        seed=seed,
        strategy=strategy,
        check_arrival=check_arrival,
        reopen_probability=reopen_probability,
    )
    metrics["elevator_detection"] = _short(evaluate_elevator_detection(n_det, det_rng)) if n_det else {}
    metrics["button_detection"] = _short(evaluate_button_detection(n_det, det_rng)) if n_det else {}
    on_stage("writing the run folder")
    save_json(folder / "trials.json", rows)
    save_json(folder / "metrics.json", metrics)
    report = Report(f"visnav teach elevator: {n_trials} randomised buildings")
    add_trials_section(report, metrics, rows)
    report.write(folder / "report.html")
    return metrics


def trials_metrics(rows: list[dict[str, Any]], **info: Any) -> dict[str, Any]:
    ok = [r for r in rows if r["success"]]
    times = np.array([r["time_to_goal_s"] for r in ok], dtype=float)
    return {
        **info,
        "n_trials": len(rows),
        "success_rate": len(ok) / len(rows),
        "time_to_goal_s": {
            "mean": float(times.mean()) if times.size else None,
            "median": float(np.median(times)) if times.size else None,
            "max": float(times.max()) if times.size else None,
        },
        "queries_asked": int(sum(r["queries_asked"] for r in rows)),
        "queries_expected": int(sum(r["queries_expected"] for r in rows)),
        "queries_asked_equals_expected": int(sum(r["queries_asked"] == r["queries_expected"] for r in rows)),
        "re_asks": int(sum(r["re_asks"] for r in rows)),
        "second_run_queries": int(sum(r["second_run_queries"] for r in rows)),
        "failures": [{"trial": r["trial"], "reason": r["failure"]} for r in rows if not r["success"]],
        "wall_time_s": float(sum(r["wall_time_s"] for r in rows)),
        **_sensing_metrics(
            {
                "floor_readings": sum(r.get("floor_readings", 0) for r in rows),
                "floor_readings_wrong": sum(r.get("floor_readings_wrong", 0) for r in rows),
                "floor_readings_unreadable": sum(r.get("floor_readings_unreadable", 0) for r in rows),
                "pointing_errors_m": [e for r in rows for e in r.get("pointing_errors_m", [])],
            }
        ),
    }


def add_trials_section(report: Report, metrics: Mapping[str, Any], rows: list[dict[str, Any]]) -> None:
    report.add_section(
        "Randomised buildings",
        (
            "Each trial: a random building (elevator pose, door and car size, corridor shapes, button layout "
            "and shapes) and a random pointing error; the simulated user teaches; then the robot runs "
            "from the start again with the stored knowledge. Success: both runs reach the goal on floor 2 "
            "and the second run asks nothing."
        ),
    )
    flat = {k: v for k, v in metrics.items() if not isinstance(v, list | dict)}
    flat.update({f"time_to_goal_s.{k}": v for k, v in metrics["time_to_goal_s"].items()})
    flat.update({f"pointing_error_m.{k}": v for k, v in metrics["pointing_error_m"].items()})
    report.add_metrics(flat)
    if metrics["failures"]:
        report.add_table(["trial", "why it failed"], [(f["trial"], f["reason"]) for f in metrics["failures"]])
    report.add_table(
        ["trial", "success", "queries", "re-asks", "2nd-run queries", "time to goal [s]"],
        [
            (
                r["trial"],
                r["success"],
                r["queries_asked"],
                r["re_asks"],
                r["second_run_queries"],
                r["time_to_goal_s"],
            )
            for r in rows
        ],
    )


# ---- visnav demo -------------------------------------------------------------------------------------------
def demo_section(
    folder: Path, report: Report, *, seed: int = 0, on_stage: StageCallback = ignore_stage
) -> dict[str, Any]:
    """The office, taught by the simulated user (lazy strategy), run twice; a section in ``report``."""
    folder.mkdir(parents=True, exist_ok=True)
    task = load_task_model("take_elevator")
    on_stage("elevator teaching: the simulated office")
    w = build_world("office", np.random.default_rng(seed))
    store = KnowledgeStore(":memory:")
    session = run_session(w, task, store=store, scope="office")
    on_stage("elevator teaching: detection on 5 random buildings")
    from visnav.pipelines.elevator_world import evaluate_button_detection, evaluate_elevator_detection

    det_rng = np.random.default_rng([seed, 1])
    metrics = session_metrics(session, world="office", strategy="lazy", seed=seed)
    metrics["elevator_detection"] = _short(evaluate_elevator_detection(5, det_rng))
    metrics["button_detection"] = _short(evaluate_button_detection(5, det_rng))
    atomic_write_text(folder / "transcript.txt", session.transcript.to_text())
    save_bundle(folder / "knowledge.json", store.export_bundle("office"))
    save_json(folder / "metrics.json", metrics)
    figures = _route_figures(folder, session, "office") + _elevator_figure(folder, session, "office")
    base = folder.parent
    add_session_section(
        report,
        base,
        session,
        metrics,
        task,
        [(p.relative_to(base) if p.is_relative_to(base) else p, c) for p, c in figures],
    )
    return metrics
