"""The teaching console's session: the simulated building, the teaching engine in its own thread, the
live view it publishes, and the person's answers, validated before they reach the robot.

Threads: the *engine thread* owns the simulation and the robot (it runs :class:`TeachingEngine`, renders
the live frames, applies the guide's keyboard steps); the web server's threads only read the published
:class:`Frame` and put validated commands and answers into queues. A malformed answer is a
:class:`AnswerError` (the web layer turns it into a 4xx with its one-line reason); nothing malformed
ever reaches the engine or the store.

Pacing: the simulation advances at ``speed`` times real time; while the robot moves a frame is published
every ``frame_interval_s`` of wall time (10 per second by default). Everything the robot senses still
comes from its own sensors; the simulator's truth is used only for the guide's walking and for the goal
check shown after a run (the evaluation).
"""

from __future__ import annotations

import base64
import json
import queue
import threading
import time
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from visnav.errors import ConfigError, VisnavError
from visnav.geometry import compose, inverse, transform_points
from visnav.maps.elevator_fit import scan_to_points
from visnav.pipelines.teach import build_world, goal_check, scope_for
from visnav.teaching.analysis import knowledge_graph
from visnav.teaching.engine import STRATEGIES, TeachingEngine, Transcript, default_registry
from visnav.teaching.model import TaskModel, TaskNode, load_task_model
from visnav.teaching.procedures import (
    CONFIRM,
    ELEVATOR_POSE,
    GUIDE,
    NUMBER,
    POINT_AREA,
    ROUTE,
    YES_NO,
    Answer,
    Outcome,
    PrimitiveCall,
    Provenance,
    Query,
    TaughtPiece,
)
from visnav.teaching.store import KnowledgeStore, check_bundle, piece_to_dict

__all__ = ["ConsoleSession", "AnswerError", "Frame", "ConsoleAbort"]

WALK_STEP_M = 0.25  # one key press moves the guide this far
MAX_ROUTE_POINTS = 500


class AnswerError(VisnavError):
    """A malformed answer or command; ``status`` is the HTTP status the web layer returns."""

    def __init__(self, message: str, status: int = 400) -> None:
        super().__init__(message)
        self.status = status


class ConsoleAbort(Exception):
    """Raised in the engine thread to end the current run (restart, shutdown)."""


@dataclass
class Question:
    """The question shown in the page: the robot's query, its widget, and the timing of its answer."""

    id: int
    query: Query
    widget: str
    asked_s: float
    image: np.ndarray | None = None
    view_yaw_rad: float | None = None
    answer: Answer | None = None
    shown_s: float | None = None
    posted_s: float | None = None


@dataclass
class Frame:
    """What the page shows, as JSON-ready data (``version`` grows with every publication)."""

    version: int = 0
    data: dict[str, Any] = field(default_factory=dict)


def _jpeg(image: np.ndarray | None, quality: int = 80) -> str | None:
    if image is None:
        return None
    ok, buf = cv2.imencode(".jpg", image, [cv2.IMWRITE_JPEG_QUALITY, quality])
    return "data:image/jpeg;base64," + base64.b64encode(buf.tobytes()).decode("ascii") if ok else None


def _finite(value: Any, what: str) -> float:
    try:
        x = float(value)
    except (TypeError, ValueError):
        raise AnswerError(f"{what} must be a number, got {value!r}") from None
    if not np.isfinite(x):
        raise AnswerError(f"{what} must be finite, got {value!r}")
    return x


class ConsoleUser:
    """The :class:`~visnav.teaching.procedures.User` behind the page: each query becomes a :class:`Question`
    and the engine thread waits for the person's validated answer (serving pan and redraw requests while
    it waits)."""

    def __init__(self, session: ConsoleSession) -> None:
        self.session = session

    def answer(self, query: Query) -> Answer:
        s = self.session
        q = s._new_question(query)
        while True:
            s._check_abort()
            try:
                answer = s._answers.get(timeout=0.05)
            except queue.Empty:
                s._serve_while_waiting()
                continue
            if answer[0] != q.id:
                continue
            q.answer = answer[1]
            robot_s = time.time()
            s._latency.append(
                {
                    "question": q.id,
                    "kind": query.kind,
                    "asked_s": q.asked_s,
                    "shown_s": q.shown_s,
                    "posted_s": q.posted_s,
                    "robot_s": robot_s,
                }
            )
            s.question = None
            if query.kind == GUIDE:
                s._start_guiding(q.answer)
            s._publish(force=True)
            return q.answer


class StampedProcedure:
    """Wraps a teaching procedure so that a taught piece's provenance says who taught it and in which run."""

    def __init__(self, procedure: Any, session: ConsoleSession) -> None:
        self.procedure = procedure
        self.kind = procedure.kind
        self.asks_user = getattr(procedure, "asks_user", True)
        self.session = session

    def teach(self, request: Any, context: Any) -> Any:
        result = self.procedure.teach(request, context)
        if not isinstance(result, TaughtPiece):
            return result
        p = result.provenance
        who = "derived by the robot" if not self.asks_user else "the person at the console"
        evidence = {**dict(p.evidence), "who": who, "run": self.session.run_id}
        return TaughtPiece(
            result.name, result.kind, result.value, Provenance(p.when, p.how, evidence, p.confidence)
        )


class LiveExecutor:
    """Wraps the building executor: the task tree's primitive states (running / done / failed)."""

    def __init__(self, executor: Any, session: ConsoleSession) -> None:
        self.executor = executor
        self.session = session

    def begin_run(self) -> None:
        self.executor.begin_run()
        self.session._floor_map.clear()

    def execute(self, call: PrimitiveCall) -> Outcome:
        s = self.session
        s.step_states[call.path] = "running"
        s._publish(force=True)
        out: Outcome = self.executor.execute(call)
        s.step_states[call.path] = "done" if out else "failed"
        s._publish(force=True)
        return out


class ConsoleSession:
    """One console: a simulated building, its robot and the teaching of one task model.

    Parameters
    ----------
    world : str
        ``office``, ``small`` or ``random`` (:func:`visnav.pipelines.teach.build_world`).
    db : path
        The knowledge store (SQLite file); a restart on the same file resumes with what was taught.
    strategy : {"lazy", "eager"}
    seed : int
        Seeds the building (``random``) and the sensor noise.
    speed : float, default=1.0
        Simulated seconds per wall-clock second.
    frame_interval_s : float, default=0.1
        Wall time between live frames while the robot moves.
    model : str or path, default="take_elevator"
    """

    def __init__(
        self,
        *,
        world: str = "office",
        db: str | Path,
        strategy: str = "lazy",
        seed: int = 0,
        speed: float = 1.0,
        frame_interval_s: float = 0.1,
        model: str | Path = "take_elevator",
    ) -> None:
        if strategy not in STRATEGIES:
            raise ConfigError(f"--strategy ({strategy!r}) must be one of: {', '.join(STRATEGIES)}")
        if not speed > 0:
            raise ConfigError(f"--speed ({speed!r}) must be > 0")
        self.world_name, self.db, self.strategy, self.seed = world, Path(db), strategy, seed
        self.speed, self.frame_interval_s = float(speed), float(frame_interval_s)
        self.task: TaskModel = load_task_model(model)
        self.graph = knowledge_graph(self.task)
        self.scope = scope_for(world, seed)
        self.world = build_world(world, np.random.default_rng(seed))
        KnowledgeStore(self.db).close()  # a bad --db fails here, before the server starts
        self.frame = Frame()
        self.question: Question | None = None
        self.step_states: dict[str, str] = {}
        self.phase = "starting"
        self.message = ""
        self.run_id = ""
        self.runs = 0
        self.pan_yaw_rad = 0.0
        self.goal: dict[str, Any] | None = None
        self.transcript = Transcript()
        self._engine: TeachingEngine | None = None
        self._lock = threading.Lock()
        self._frame_lock = threading.Lock()
        self._answers: queue.Queue[tuple[int, Answer]] = queue.Queue()
        self._commands: queue.Queue[tuple[str, Any]] = queue.Queue()
        self._walks: queue.Queue[tuple[float, float]] = queue.Queue()
        self._abort = threading.Event()
        self._stop = threading.Event()
        self._redraw = threading.Event()
        self._store_dirty = threading.Event()
        self._latency: list[dict[str, Any]] = []
        self._next_question = 1
        self._last_pub = 0.0
        self._wall0 = 0.0
        self._sim0 = 0.0
        self._floor_map: dict[tuple[int, int], int] = {}
        self._thread: threading.Thread | None = None
        self._display_rng = np.random.default_rng([seed, 77])  # the live view's scan noise
        self._view_cache: tuple[Any, ...] | None = None
        self.world.sim.on_tick = self._on_tick

    # ---- lifecycle ---------------------------------------------------------------------------------
    def start(self) -> None:
        """Start the engine thread; the first run starts at once with the session's strategy."""
        self._commands.put(("run", self.strategy))
        self._thread = threading.Thread(target=self._main, name="visnav-console-engine", daemon=True)
        self._thread.start()

    def stop(self, timeout_s: float = 5.0) -> None:
        self._stop.set()
        self._abort.set()
        if self._thread is not None:
            self._thread.join(timeout_s)

    def _main(self) -> None:
        store = KnowledgeStore(self.db)  # the engine thread's own connection
        try:
            while not self._stop.is_set():
                try:
                    cmd, arg = self._commands.get(timeout=0.1)
                except queue.Empty:
                    continue
                if cmd == "run":
                    self._run(store, str(arg))
        finally:
            store.close()

    def _run(self, store: KnowledgeStore, strategy: str) -> None:
        self._abort.clear()
        self.strategy = strategy
        self.runs += 1
        self.run_id = f"run {self.runs} ({strategy}, {time.strftime('%Y-%m-%d %H:%M:%S')})"
        self.step_states = {}
        self.goal = None
        sim = self.world.sim
        sim.stop_guide()
        sim.reset(1)
        self._floor_map.clear()
        self._wall0, self._sim0 = time.monotonic(), sim.t_s
        registry = default_registry({k: StampedProcedure(p, self) for k, p in self.world.procedures.items()})
        engine = TeachingEngine(
            self.task,
            registry,
            user=ConsoleUser(self),
            executor=LiveExecutor(self.world.executor, self),
            store=store,
            scope=self.scope,
            robot=self.world.robot,
            strategy=strategy,
            transcript=self.transcript,
        )
        self._engine = engine
        self.phase, self.message = "running", f"{self.run_id}: started"
        self._publish(force=True)
        try:
            result = engine.run()
        except ConsoleAbort:
            self.phase, self.message = "stopped", f"{self.run_id}: stopped"
            self.question = None
            self._publish(force=True)
            return
        except VisnavError as exc:
            self.phase, self.message = "failed", f"{self.run_id}: {exc}"
            self.question = None
            self._publish(force=True)
            return
        self.goal = goal_check(self.world)
        reached = "reached the goal" if self.goal["reached"] else "did not reach the goal"
        self.phase = "done" if result.success and self.goal["reached"] else "failed"
        self.message = (
            f"{self.run_id}: {result.reason}; {reached} (floor {self.goal['floor']}, "
            f"{self.goal['distance_m']:.2f} m from it); {result.queries_asked} question(s) asked"
        )
        self._publish(force=True)

    def _check_abort(self) -> None:
        if self._abort.is_set():
            raise ConsoleAbort()

    # ---- engine-thread hooks -------------------------------------------------------------------------
    def _on_tick(self) -> None:
        """After every simulation step: apply the guide's keyboard steps, pace, publish a frame."""
        self._check_abort()
        sim = self.world.sim
        while True:
            try:
                d = self._walks.get_nowait()
            except queue.Empty:
                break
            sim.walk_guide(np.asarray(d, dtype=float))
        if self._store_dirty.is_set() and self._engine is not None:
            self._store_dirty.clear()
            self._reload_knowledge()
        target = self._wall0 + (sim.t_s - self._sim0) / self.speed
        ahead = target - time.monotonic()
        if ahead > 0:
            time.sleep(min(ahead, 0.5))
        elif ahead < -1.0:  # far behind (rendering): do not try to catch up
            self._wall0, self._sim0 = time.monotonic(), sim.t_s
        self._publish()

    def _serve_while_waiting(self) -> None:
        """While a question waits: redraw after a pan, apply forgets and imports, keep the clock still."""
        self._wall0, self._sim0 = time.monotonic(), self.world.sim.t_s
        if self._store_dirty.is_set():
            self._store_dirty.clear()
            self._reload_knowledge()
            self._redraw.set()
        if self._redraw.is_set():
            self._redraw.clear()
            self._publish(force=True)

    def _reload_knowledge(self) -> None:
        engine = self._engine
        if engine is None:
            return
        engine.reload()

    def _new_question(self, query: Query) -> Question:
        widget = {
            GUIDE: "guide",
            POINT_AREA: "point",
            CONFIRM: "confirm",
            NUMBER: "number",
            YES_NO: "yes_no",
        }.get(query.kind, "yes_no")
        with self._lock:
            q = Question(self._next_question, query, widget, time.time())
            self._next_question += 1
        sim = self.world.sim
        if query.kind == CONFIRM:
            q.image = sim.last_image
            q.view_yaw_rad = float(query.payload.get("view_yaw_rad", sim.last_yaw_rad))
        elif query.kind == POINT_AREA:
            self.pan_yaw_rad = self._initial_pan(query)
        self.question = q
        self._publish(force=True)
        return q

    def _initial_pan(self, query: Query) -> float:
        """Pan the camera at the elevator's door when the elevator is known (a button is near it)."""
        engine = self._engine
        if engine is None or query.payload.get("frame") != "elevator":
            return self.pan_yaw_rad
        elev = next((p for p in engine.knowledge.values() if p.kind == ELEVATOR_POSE), None)
        if elev is None:
            return self.pan_yaw_rad
        T_robot_E = compose(inverse(self.world.robot.pose_estimate()), np.asarray(elev.value["pose"], float))
        return float(np.arctan2(T_robot_E[1], T_robot_E[0]))

    def _start_guiding(self, answer: Answer) -> None:
        sim = self.world.sim
        if answer.path_xy_m:
            sim.start_guide(np.asarray(answer.path_xy_m, dtype=float))
        else:  # keyboard: the guide stands beside the robot and waits for the arrow keys
            sim.stop_guide()
            sim.walk_guide(np.zeros(2))

    # ---- frames --------------------------------------------------------------------------------------
    def _publish(self, force: bool = False) -> None:
        now = time.monotonic()
        if not force and now - self._last_pub < self.frame_interval_s:
            return
        self._last_pub = now
        data = self._frame_data()
        with self._frame_lock:
            self.frame = Frame(self.frame.version + 1, data)

    def _frame_data(self) -> dict[str, Any]:
        sim, robot = self.world.sim, self.world.robot
        pose = robot.pose_estimate()
        # the images and the scan change only when the simulation has moved on or the camera was panned:
        # a question asked at the same instant reuses them (it reaches the page a render sooner)
        key = (round(sim.t_s, 4), round(self.pan_yaw_rad, 6), sim.floor, len(sim.lit))
        cached = self._view_cache
        if cached is None or cached[0] != key:
            ranges = sim.scanner.scan(sim.walls(), sim.pose, self._display_rng)  # not the simulation's draws
            pts = transform_points(pose, scan_to_points(robot.scan_angles_rad, ranges))[::3]
            for x, y in np.round(pts / 0.1).astype(int):
                self._floor_map[(int(x), int(y))] = self._floor_map.get((int(x), int(y)), 0) + 1
            front, _, _ = sim.render_view(self.pan_yaw_rad, noise=False)
            size = [front.camera.width_px, front.camera.height_px]
            cached = (
                key,
                np.round(pts, 2).tolist(),
                _jpeg(front.image),
                _jpeg(sim.omni_image(noise=False)),
                size,
            )
            self._view_cache = cached
        _, scan, front_jpeg, omni_jpeg, front_size = cached
        seen = np.array([k for k, n in self._floor_map.items() if n >= 2], dtype=float).reshape(-1, 2) * 0.1
        q = self.question
        person = sim.person.xy.tolist() if sim.person is not None else None
        return {
            "t_s": round(sim.t_s, 2),
            "phase": self.phase,
            "message": self.message,
            "strategy": self.strategy,
            "run": self.run_id,
            "robot": {"pose": [round(float(v), 3) for v in pose], "floor": int(robot.floor)},
            "scan": scan,
            "seen": np.round(seen, 1).tolist(),
            "person": person,
            "front": front_jpeg,
            "front_yaw": self.pan_yaw_rad,
            "front_size": front_size,
            "omni": omni_jpeg,
            "knowledge": self._knowledge_view(),
            "tree": self._tree_view(),
            "network": self._network_view(),
            "question": self._question_view(q),
            "transcript": [{"speaker": e.speaker, "text": e.text} for e in self.transcript.entries[-14:]],
            "goal": self.goal,
        }

    def _known(self) -> Mapping[str, TaughtPiece]:
        engine = self._engine
        return dict(engine.knowledge) if engine is not None else {}

    def _knowledge_view(self) -> dict[str, Any]:
        """The taught routes and the elevator model in the map frame (the 2-D map's overlays)."""
        known = self._known()
        elev = next((p for p in known.values() if p.kind == ELEVATOR_POSE), None)
        T_map_E = np.asarray(elev.value["pose"], dtype=float) if elev is not None else None
        routes = []
        for name, piece in known.items():
            if piece.kind != ROUTE:
                continue
            pts = np.asarray(piece.value.get("waypoints_xy_m", []), dtype=float).reshape(-1, 2)
            if str(piece.value.get("frame", "")) == "elevator":
                if T_map_E is None:
                    continue
                pts = transform_points(T_map_E, pts)
            routes.append({"name": name, "points": np.round(pts, 2).tolist()})
        elevator = None
        if elev is not None:
            elevator = {
                "pose": [round(float(v), 3) for v in elev.value["pose"]],
                "gap_width_m": float(elev.value.get("gap_width_m", 1.0)),
                "recess_m": float(elev.value.get("recess_m", 0.15)),
            }
        return {"routes": routes, "elevator": elevator}

    def _tree_view(self) -> list[dict[str, Any]]:
        asking = self.question.query.piece if self.question is not None else None
        out: list[dict[str, Any]] = []

        def state_of(node: TaskNode) -> str:
            if node.step is not None:
                st = self.step_states.get(node.path, "pending")
                if st in ("pending", "running") and asking and asking in node.step.needs.values():
                    return "waiting"
                return st
            states = [state_of(c) for c in node.children]
            for s in ("waiting", "running", "failed"):
                if s in states:
                    return s
            return "done" if states and all(s == "done" for s in states) else "pending"

        def walk(node: TaskNode, depth: int) -> None:
            kind = "primitive" if node.step is not None else "macro"
            label = node.name + (f" [{node.step.primitive}: {node.step.action}]" if node.step else "")
            out.append(
                {"path": node.path, "label": label, "depth": depth, "kind": kind, "state": state_of(node)}
            )
            for child in node.children:
                walk(child, depth + 1)

        walk(self.task.root, 0)
        return out

    def _network_view(self) -> dict[str, Any]:
        import networkx as nx

        known = self._known()
        asking = self.question.query.piece if self.question is not None else None
        nodes = []
        layers = list(nx.topological_generations(self.graph))
        for depth, layer in enumerate(layers):
            for k, name in enumerate(sorted(layer)):
                spec = self.task.pieces[name]
                if name == asking:
                    status = "asking"
                elif spec.given:
                    status = "given"
                elif name in known:
                    status = "derived" if known[name].provenance.how.startswith("derived") else "known"
                else:
                    status = "missing"
                nodes.append(
                    {
                        "name": name,
                        "kind": spec.kind,
                        "status": status,
                        "layer": depth,
                        "slot": k,
                        "n": len(layer),
                    }
                )
        edges = [[a, b] for a, b in self.graph.edges]
        return {"nodes": nodes, "edges": edges, "layers": len(layers)}

    def _question_view(self, q: Question | None) -> dict[str, Any] | None:
        if q is None:
            return None
        payload = {k: v for k, v in q.query.payload.items() if k != "template"}
        view: dict[str, Any] = {
            "id": q.id,
            "kind": q.query.kind,
            "widget": q.widget,
            "piece": q.query.piece,
            "prompt": q.query.prompt,
            "payload": json.loads(json.dumps(payload, default=float)),
        }
        if q.image is not None:
            view["image"] = _jpeg(q.image, 85)
            view["image_size"] = [int(q.image.shape[1]), int(q.image.shape[0])]
            view["view_yaw_rad"] = q.view_yaw_rad
        return view

    def snapshot(self) -> Frame:
        with self._frame_lock:
            return self.frame

    # ---- commands from the page (web threads) --------------------------------------------------------
    def submit_answer(self, data: Mapping[str, Any]) -> dict[str, Any]:
        """Validate an answer to the pending question and hand it to the robot (raises AnswerError)."""
        q = self.question
        if not isinstance(data, Mapping):
            raise AnswerError("the answer must be a JSON object")
        qid = data.get("id")
        if q is None:
            raise AnswerError("no question is waiting for an answer", 409)
        if qid != q.id:
            raise AnswerError(f"question {qid!r} is not the one waiting (it is {q.id})", 409)
        if q.answer is not None or q.posted_s is not None:
            raise AnswerError(f"question {q.id} has already been answered", 409)
        answer = self._parse(q, data)
        with self._lock:
            if q.posted_s is not None:
                raise AnswerError(f"question {q.id} has already been answered", 409)
            q.posted_s = time.time()
            shown = data.get("shown_at_ms")
            q.shown_s = _finite(shown, "shown_at_ms") / 1000.0 if shown is not None else None
        self._answers.put((q.id, answer))
        return {"ok": True, "question": q.id}

    def _parse(self, q: Question, data: Mapping[str, Any]) -> Answer:
        kind = q.query.kind
        if kind == POINT_AREA:
            return self._parse_point(q, data)
        if kind == CONFIRM:
            yes = data.get("yes")
            if not isinstance(yes, bool):
                raise AnswerError("confirm: 'yes' must be true or false")
            pixel = None
            if not yes and data.get("pixel_uv") is not None:
                w, h = (
                    (int(v) for v in (q.image.shape[1], q.image.shape[0])) if q.image is not None else (0, 0)
                )
                pixel = self._pixel(data.get("pixel_uv"), w, h)
            return Answer(kind=CONFIRM, yes=yes, pixel_uv=pixel)
        if kind == YES_NO:
            yes = data.get("yes")
            if not isinstance(yes, bool):
                raise AnswerError("'yes' must be true or false")
            return Answer(kind=YES_NO, yes=yes)
        if kind == NUMBER:
            x = _finite(data.get("number"), "number")
            lo = float(q.query.payload.get("min", -np.inf))
            hi = float(q.query.payload.get("max", np.inf))
            unit = q.query.payload.get("unit", "")
            if not lo <= x <= hi:
                raise AnswerError(f"{x:g} {unit} is outside the range {lo:g}-{hi:g} {unit}")
            return Answer(kind=NUMBER, number=x)
        if kind == GUIDE:
            mode = data.get("mode")
            if mode == "keyboard":
                return Answer(kind=GUIDE, text="walking with the keyboard")
            if mode != "route":
                raise AnswerError("guide: 'mode' must be 'route' (a drawn route) or 'keyboard'")
            path = data.get("path_xy_m")
            if not isinstance(path, list) or not 2 <= len(path) <= MAX_ROUTE_POINTS:
                raise AnswerError(f"guide: 'path_xy_m' must be a list of 2-{MAX_ROUTE_POINTS} [x, y] points")
            pts = []
            for i, p in enumerate(path):
                if not isinstance(p, list | tuple) or len(p) != 2:
                    raise AnswerError(f"guide: point {i} must be [x, y]")
                pts.append((_finite(p[0], f"point {i} x"), _finite(p[1], f"point {i} y")))
            arr = np.asarray(pts)
            if float(np.sum(np.linalg.norm(np.diff(arr, axis=0), axis=1))) < 0.5:
                raise AnswerError("guide: the drawn route is shorter than 0.5 m")
            if np.abs(arr - self.world.robot.pose_estimate()[:2]).max() > 100.0:
                raise AnswerError("guide: the route leaves the map (more than 100 m from the robot)")
            return Answer(kind=GUIDE, path_xy_m=tuple(pts), text="walking the drawn route")
        raise AnswerError(f"questions of kind {kind!r} cannot be answered here")

    def _pixel(self, value: Any, width: int, height: int) -> tuple[float, float]:
        if not isinstance(value, list | tuple) or len(value) != 2:
            raise AnswerError("pixel_uv must be [u, v]")
        u, v = _finite(value[0], "pixel u"), _finite(value[1], "pixel v")
        if not (0 <= u < width and 0 <= v < height):
            raise AnswerError(f"the click ({u:.0f}, {v:.0f}) is outside the {width}x{height} camera image")
        return u, v

    def _parse_point(self, q: Question, data: Mapping[str, Any]) -> Answer:
        cam = self.world.sim.camera
        if data.get("pixel_uv") is not None:
            u, v = self._pixel(data.get("pixel_uv"), cam.width_px, cam.height_px)
            yaw = _finite(data.get("view_yaw_rad", self.pan_yaw_rad), "view_yaw_rad")
            return Answer(
                kind=POINT_AREA, pixel_uv=(u, v), view_yaw_rad=yaw, text="clicked on the camera image"
            )
        if data.get("point_xy_m") is not None:
            p = data.get("point_xy_m")
            if not isinstance(p, list | tuple) or len(p) != 2:
                raise AnswerError("point_xy_m must be [x, y]")
            x, y = _finite(p[0], "point x"), _finite(p[1], "point y")
            if float(np.hypot(*(np.array([x, y]) - self.world.robot.pose_estimate()[:2]))) > 15.0:
                raise AnswerError("the clicked place is more than 15 m from the robot: beyond its laser")
            radius = _finite(data.get("radius_m", 0.6), "radius_m")
            if not 0.05 <= radius <= 3.0:
                raise AnswerError(f"radius_m ({radius:g}) must be in 0.05-3 m")
            return Answer(
                kind=POINT_AREA, point_xy_m=(x, y), radius_m=radius, frame="map", text="clicked on the map"
            )
        raise AnswerError("point: give 'pixel_uv' (a click on the camera image) or 'point_xy_m' (on the map)")

    def pan(self, data: Mapping[str, Any]) -> dict[str, Any]:
        d = _finite(data.get("delta_deg") if isinstance(data, Mapping) else None, "delta_deg")
        if abs(d) > 180:
            raise AnswerError(f"delta_deg ({d:g}) must be within +-180")
        self.pan_yaw_rad = float(
            np.arctan2(np.sin(self.pan_yaw_rad + np.deg2rad(d)), np.cos(self.pan_yaw_rad + np.deg2rad(d)))
        )
        self._redraw.set()
        return {"ok": True, "pan_deg": float(np.rad2deg(self.pan_yaw_rad))}

    def walk(self, data: Mapping[str, Any]) -> dict[str, Any]:
        """One step of the guide (keyboard): ``dx``, ``dy`` in {-1, 0, 1} in the map frame."""
        if not isinstance(data, Mapping):
            raise AnswerError("walk: expected {dx, dy}")
        dx, dy = data.get("dx"), data.get("dy")
        if dx not in (-1, 0, 1) or dy not in (-1, 0, 1) or isinstance(dx, bool) or isinstance(dy, bool):
            raise AnswerError("walk: 'dx' and 'dy' must be -1, 0 or 1")
        if self.world.sim.person is None:
            raise AnswerError(
                "walk: nobody is guiding now (answer a guiding question with the keyboard first)", 409
            )
        self._walks.put((WALK_STEP_M * dx, WALK_STEP_M * dy))
        return {"ok": True}

    def restart(self, data: Mapping[str, Any]) -> dict[str, Any]:
        strategy = data.get("strategy", self.strategy) if isinstance(data, Mapping) else None
        if strategy not in STRATEGIES:
            raise AnswerError(f"strategy ({strategy!r}) must be one of: {', '.join(STRATEGIES)}")
        self._abort.set()
        self._commands.put(("run", strategy))
        return {"ok": True, "strategy": strategy}

    # ---- the knowledge store (web threads: their own connections) ------------------------------------
    def store_rows(self) -> list[dict[str, Any]]:
        """The store's current pieces of this building with their provenance: how, who (the console stamps
        it), when, in which run, and the row's origin (``taught`` or ``imported:<source>``)."""
        with KnowledgeStore(self.db) as store:
            current = store.load(self.scope)
            origin = {h["name"]: h["origin"] for h in store.history(self.scope) if h["revoked_at"] is None}
        rows = []
        for name, piece in current.items():
            ev = dict(piece.provenance.evidence)
            rows.append(
                {
                    "name": name,
                    "kind": piece.kind,
                    "how": piece.provenance.how,
                    "when": piece.provenance.when,
                    "confidence": piece.provenance.confidence,
                    "who": ev.get("who", "?"),
                    "run": ev.get("run", ""),
                    "origin": origin.get(name, "taught"),
                    "in_model": name in self.task.pieces,
                }
            )
        return rows

    def forget(self, data: Mapping[str, Any]) -> dict[str, Any]:
        name = data.get("name") if isinstance(data, Mapping) else None
        if not isinstance(name, str) or not name:
            raise AnswerError("forget: 'name' must be a piece's name")
        with KnowledgeStore(self.db) as store:
            if store.get(self.scope, name) is None:
                raise AnswerError(f"forget: no taught piece {name!r} in the store", 404)
            store.revoke(self.scope, name, "forgotten at the console")
        self._store_dirty.set()
        if data.get("reteach"):
            self.restart({"strategy": self.strategy})
        return {"ok": True, "forgot": name}

    def export_bundle(self) -> dict[str, Any]:
        with KnowledgeStore(self.db) as store:
            return store.export_bundle(self.scope)

    def import_bundle(self, bundle: Any) -> dict[str, Any]:
        try:
            pieces = check_bundle(bundle, "the uploaded bundle")
        except VisnavError as exc:
            raise AnswerError(str(exc)) from None
        for p in pieces:
            try:
                json.dumps(piece_to_dict(p), allow_nan=False)
            except (TypeError, ValueError) as exc:
                raise AnswerError(f"the uploaded bundle: piece {p.name!r}: {exc}") from None
        with KnowledgeStore(self.db) as store:
            n = store.import_bundle(bundle, scope=self.scope, source="console upload")
        self._store_dirty.set()
        return {"ok": True, "imported": n}

    # ---- figures -------------------------------------------------------------------------------------
    def latency(self) -> dict[str, Any]:
        """Question-to-robot times [ms] over the answered questions: page display (asked -> shown), the
        answer's way (posted -> robot) and the whole (shown -> robot, with the person's reaction)."""
        rows = [r for r in self._latency if r["shown_s"] is not None and r["posted_s"] is not None]

        def stats(values: list[float]) -> dict[str, Any]:
            v = np.asarray(values, dtype=float) * 1000.0
            if v.size == 0:
                return {"n": 0, "median_ms": None, "p95_ms": None}
            return {"n": int(v.size), "median_ms": float(np.median(v)), "p95_ms": float(np.percentile(v, 95))}

        return {
            "asked_to_shown": stats([r["shown_s"] - r["asked_s"] for r in rows]),
            "posted_to_robot": stats([r["robot_s"] - r["posted_s"] for r in rows]),
            "shown_to_robot": stats([r["robot_s"] - r["shown_s"] for r in rows]),
            "system": stats([(r["shown_s"] - r["asked_s"]) + (r["robot_s"] - r["posted_s"]) for r in rows]),
            "rows": rows,
        }
