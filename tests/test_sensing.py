"""The robot senses what it is told (issue 13): the floor display read from pixels, arrival checking as a
choice, pointing gestures seen by the cameras, the task model's object models fed to the detectors,
eager teaching that drives instead of teleporting, and a number asked with its unit and range."""

from __future__ import annotations

import re

import numpy as np
import pytest

from visnav.geometry import compose, inverse
from visnav.pipelines.elevator_world import make_world
from visnav.sim.building import office_building
from visnav.teaching.model import DATA_DIR, load_task_model
from visnav.teaching.procedures import (
    BUTTON_POSE_AND_VIEW,
    ELEVATOR_POSE,
    NUMBER,
    QUANTITY,
    ROUTE,
    Answer,
    Rejection,
    TaughtPiece,
    TeachingContext,
    TeachingRequest,
)
from visnav.teaching.skills import DisplayModel, read_floor_display
from visnav.vision.floor_display import DIGIT_SEGMENTS, NoDigit, read_digit


def _context(world, model=None) -> TeachingContext:
    objects = dict(model.objects) if model is not None else {}
    return TeachingContext(
        user=world.user,
        robot=world.robot,
        knowledge={},
        robot_model={},
        object_models=objects,
        say=lambda _: None,
        ask=world.user.answer,
    )


# ---- the floor display -------------------------------------------------------------------------------
@pytest.mark.parametrize(
    "pose_E",
    [(1.0, 0.0, np.pi), (1.1, -0.4, -np.pi / 2), (1.2, 0.5, np.pi + 0.4), (0.9, -0.3, np.pi - 0.5)],
)
def test_every_digit_is_read_from_the_rendered_display(pose_E):
    """Inside the car, from frontal and oblique places (the robot after pushing the panel button), the
    digit the car's display shows is read from the camera's pixels, with the robot's own pose estimate."""
    w = make_world(office_building(), np.random.default_rng(0))
    sim, b = w.sim, w.building
    sim.car.floor, sim.car.trip = 1, None
    sim.teleport(compose(b.T_world_E, np.asarray(pose_E, dtype=float)))
    T_robot_E = compose(inverse(w.robot.pose_estimate()), b.T_world_E)
    for digit in range(10):
        sim.car.floor = digit  # the display shows the car's floor
        got = read_floor_display(w.robot, T_robot_E, b.config.gap_width_m, b.config.door_recess_m)
        assert got.floor == digit, (digit, got)


def test_the_display_is_not_guessed_when_it_cannot_be_seen():
    w = make_world(office_building(), np.random.default_rng(0))
    sim, b = w.sim, w.building
    sim.car.floor, sim.car.trip = 1, None
    for pose_E in ((-1.5, 0.0, 0.0), (0.7, -0.6, -np.pi / 2)):  # in the hall; in the car, beside the display
        sim.teleport(compose(b.T_world_E, np.array(pose_E)))
        T_robot_E = compose(inverse(w.robot.pose_estimate()), b.T_world_E)
        got = read_floor_display(w.robot, T_robot_E, b.config.gap_width_m, b.config.door_recess_m)
        assert got.floor is None and got.reason, (pose_E, got)
    # a pattern of segments that is no digit is not read as the nearest one
    img = np.full((60, 40, 3), 30, np.uint8)
    img[5:10, 8:30] = (70, 235, 60)  # segment a only
    img[28:33, 8:30] = (70, 235, 60)  # and g
    out = read_digit(img, (0, 0, 40, 60))
    assert isinstance(out, NoDigit) and "no digit" in out.reason
    assert set(DIGIT_SEGMENTS) == set(range(10))


def test_a_display_model_in_the_wrong_place_reads_nothing():
    """The reader looks where the object model says: a display model 40 cm too high finds no digit."""
    w = make_world(office_building(), np.random.default_rng(0))
    sim, b = w.sim, w.building
    sim.teleport(compose(b.T_world_E, np.array([1.1, 0.0, np.pi])))
    sim.car.floor, sim.car.trip = 2, None
    T_robot_E = compose(inverse(w.robot.pose_estimate()), b.T_world_E)
    args = (w.robot, T_robot_E, b.config.gap_width_m, b.config.door_recess_m)
    assert read_floor_display(*args, DisplayModel()).floor == 2
    assert read_floor_display(*args, DisplayModel(height_m=1.9, search_m=0.05)).floor is None


def test_arrival_checking_is_a_choice_and_both_modes_differ_when_the_door_reopens():
    """Someone calls the car as its door closes after the floor button (probability 1 here): the robot that
    does not check gets off at floor 1 believing it arrived; the one that reads the display stays on. The
    simulated user points by holding the LED device up (a gesture the robot's cameras see); the error of
    what the robot perceived is measured."""
    from visnav.pipelines.teach import build_world, run_session

    task = load_task_model("take_elevator")

    def got_off_at_floor_1(w, s) -> bool:
        t_push = next(t for t, what in w.sim.car.log if what == "car button 2")
        track = s.tracks["first_true"]
        sel = (track[:, 0] > t_push) & (track[:, 0] < t_push + 25.0) & (track[:, 1] == 1)
        xy_E = (track[sel, 2:4] - w.building.T_world_E[:2]) @ np.array(
            [
                [np.cos(w.building.T_world_E[2]), -np.sin(w.building.T_world_E[2])],
                [np.sin(w.building.T_world_E[2]), np.cos(w.building.T_world_E[2])],
            ]
        )
        return bool(np.any(xy_E[:, 0] < -0.4))  # back in the floor-1 hall

    w = build_world("office", np.random.default_rng(0), check_arrival=False, reopen_probability=1.0)
    s = run_session(w, task)
    assert got_off_at_floor_1(w, s) and not s.success
    assert w.executor.floor_readings == []  # it never looked at the display
    w = build_world("office", np.random.default_rng(0), check_arrival=True, reopen_probability=1.0)
    s = run_session(w, task)
    assert s.success, s.explain()
    assert not got_off_at_floor_1(w, s)
    readings = w.executor.floor_readings
    assert any(r["read"] == 1 for r in readings) and readings[-1]["read"] == 2  # it saw floor 1 and stayed
    assert all(r["read"] == r["shown"] for r in readings)
    # pointing was a gesture the cameras saw: every one measured, a few centimetres off, never exact
    pointings = [line for line in w.user.log if line.startswith("point ")]
    errors = np.asarray(w.user.pointing_errors_m)
    assert errors.size == len(pointings) >= 3
    assert 0.0 < errors.min() and errors.max() < 0.3
    assert any("pointing with the LED device" in e.text for e in s.transcript.entries)


# ---- pointing ------------------------------------------------------------------------------------------
def test_a_click_ray_on_the_camera_image_points_at_the_button():
    """The console's click: a pixel of the camera image becomes a viewing ray, the laser gives the range."""
    import dataclasses

    w = make_world(office_building(), np.random.default_rng(3))
    w.sim.teleport(compose(w.building.T_world_E, np.array([-1.7, 0.3, 0.1])))
    ctx = _context(w)
    elevator = w.procedures[ELEVATOR_POSE].teach(
        TeachingRequest("elevator_f1", ELEVATOR_POSE, {"floor": 1}), ctx
    )
    assert isinstance(elevator, TaughtPiece), elevator
    w.sim.stop_guide()
    true = w.building.button("call_up_f1")
    rel = compose(inverse(w.sim.pose), compose(w.building.T_world_E, np.array([*true.centre_E[:2], 0.0])))
    yaw = float(np.arctan2(rel[1], rel[0]))
    view, shown, boxes = w.sim.render_view(yaw, noise=False)
    box = boxes[[bt.name for bt in shown].index(true.name)]
    click = Answer(
        kind="point_area", pixel_uv=((box[0] + box[2]) / 2, (box[1] + box[3]) / 2), view_yaw_rad=yaw
    )

    def ask(query):
        return click if query.kind == "point_area" else w.user.answer(query)

    w.user._current["call_button_f1"] = true.name  # the person confirms the button they clicked
    ctx = dataclasses.replace(ctx, ask=ask)
    req = TeachingRequest("call_button_f1", BUTTON_POSE_AND_VIEW, {"floor": 1}, {"elevator": elevator})
    piece = w.procedures[BUTTON_POSE_AND_VIEW].teach(req, ctx)
    assert isinstance(piece, TaughtPiece), getattr(piece, "reason", "")
    assert np.linalg.norm(np.asarray(piece.value["xyz_m"]) - true.centre_E) < 0.03
    outside = dataclasses.replace(click, pixel_uv=(5000.0, 10.0))
    ctx = dataclasses.replace(ctx, ask=lambda q: outside if q.kind == "point_area" else w.user.answer(q))
    rej = w.procedures[BUTTON_POSE_AND_VIEW].teach(req, ctx)
    assert isinstance(rej, Rejection) and "outside" in rej.reason


# ---- object models feed the detectors ------------------------------------------------------------------
def _edited_model(tmp_path, pattern: str, replacement: str):
    text = (DATA_DIR / "take_elevator.yaml").read_text()
    new, n = re.subn(pattern, replacement, text)
    assert n == 1, pattern
    path = tmp_path / "take_elevator.yaml"
    path.write_text(new)
    return load_task_model(path)


def _teach_elevator(model, seed=2):
    w = make_world(office_building(), np.random.default_rng(seed), pointing_error_m=0.03)
    w.sim.teleport(compose(w.building.T_world_E, np.array([-1.7, 0.3, 0.1])))
    deps = {"model": _model_piece(model, "elevator_model")}
    req = TeachingRequest("elevator_f1", ELEVATOR_POSE, {"floor": 1}, deps)
    return w, w.procedures[ELEVATOR_POSE].teach(req, _context(w, model))


def _model_piece(model, name):
    from visnav.teaching.procedures import Provenance

    spec = model.pieces[name]
    return TaughtPiece(name, spec.kind, spec.value, Provenance("t", "given"))


def test_the_elevator_model_door_width_decides_what_the_laser_finds(tmp_path):
    shipped = load_task_model("take_elevator")
    _, ok = _teach_elevator(shipped)
    assert isinstance(ok, TaughtPiece), getattr(ok, "reason", "")
    wide = _edited_model(tmp_path, r"door_width_m: \[0\.8, 1\.4\]", "door_width_m: [1.3, 1.6]")
    _, rej = _teach_elevator(wide)
    assert isinstance(rej, Rejection) and "gap" in rej.reason  # the office's 1.0 m door is not one


def test_the_button_model_size_decides_what_is_offered(tmp_path):
    def teach(model):
        w, elevator = _teach_elevator(model, seed=3)
        assert isinstance(elevator, TaughtPiece)
        deps = {"elevator": elevator, "model": _model_piece(model, "button_model")}
        req = TeachingRequest(
            "call_button_f1", BUTTON_POSE_AND_VIEW, {"floor": 1, "object": "call_button"}, deps
        )
        return w.procedures[BUTTON_POSE_AND_VIEW].teach(req, _context(w, model))

    assert isinstance(teach(load_task_model("take_elevator")), TaughtPiece)  # the office: circles, 6 cm
    tiny = _edited_model(tmp_path, r"size_m: \[0\.02, 0\.08\]", "size_m: [0.01, 0.02]")
    rej = teach(tiny)
    assert isinstance(rej, Rejection) and "none of the model's size" in rej.reason


def test_the_led_model_hue_decides_whether_the_guide_is_followed(tmp_path):
    def teach(model):
        w = make_world(office_building(), np.random.default_rng(1))
        deps = {"device": _model_piece(model, "led_device")}
        params = {"floor": 1, "frame": "map:1", "from": "start", "to": "elevator_hall"}
        return w.procedures[ROUTE].teach(
            TeachingRequest("route_to_hall", ROUTE, params, deps), _context(w, model)
        )

    assert isinstance(teach(load_task_model("take_elevator")), TaughtPiece)
    green = _edited_model(tmp_path, r"hue_deg: \[345, 15\]", "hue_deg: [100, 140]")
    rej = teach(green)
    assert isinstance(rej, Rejection) and "lost the LED device" in rej.reason


# ---- eager teaching drives, a number is asked with its range ----------------------------------------------
def test_eager_teaching_drives_and_is_guided_never_teleported(monkeypatch):
    from visnav.pipelines.teach import build_world, run_session
    from visnav.sim.building_sim import BuildingSim

    def no_teleport(self, *a, **k):
        raise AssertionError("eager teaching teleported the robot")

    w = build_world("office", np.random.default_rng(0))
    monkeypatch.setattr(BuildingSim, "teleport", no_teleport)
    s = run_session(w, load_task_model("take_elevator"), strategy="eager")
    assert s.success, s.explain()
    assert s.first.first_execution_index == 5  # every query before the first primitive
    # the person guided the robot in the hall and into the car: the true track never jumps
    true = s.tracks["first_true"]
    same_run = np.diff(true[:, 0]) > 0
    steps = np.hypot(*np.diff(true[:, 2:4], axis=0).T)
    resets = np.hypot(*(true[1:, 2:4] - w.building.start_pose_world(1)[:2]).T) < 1e-9
    assert steps[same_run & ~resets].max() < 0.2


def test_a_number_is_asked_with_its_unit_and_range():
    from visnav.teaching.skills import QuantityByAsking

    asked = []

    def ask(query):
        asked.append(query)
        return Answer(kind=NUMBER, number=[5.0, 1.2][len(asked) - 1])

    ctx = TeachingContext(None, None, {}, {}, {}, lambda _: None, ask)
    req = TeachingRequest("wait_distance", QUANTITY, {"unit": "m", "min": 0.5, "max": 2.0})
    first = QuantityByAsking().teach(req, ctx)
    assert isinstance(first, Rejection) and "outside 0.5-2 m" in first.reason
    assert asked[0].kind == NUMBER and asked[0].payload == {"unit": "m", "min": 0.5, "max": 2.0}
    piece = QuantityByAsking().teach(req, ctx)
    assert isinstance(piece, TaughtPiece) and piece.value == {"value": 1.2, "unit": "m"}
