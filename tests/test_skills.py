"""Sensor-based teaching procedures and skills: LED tracking, free-space planning, trace following under
odometry drift, teaching by guiding / pointing, wrong answers, and a whole taught elevator trip."""

from __future__ import annotations

import numpy as np
import pytest

from visnav.errors import ConfigError
from visnav.geometry import compose, inverse, transform_points, wrap_angle
from visnav.pipelines.elevator_world import make_world
from visnav.sim.building import office_building
from visnav.sim.building_render import PersonState, render_omni
from visnav.sim.building_sim import BuildingSim
from visnav.sim.odometry import EncoderErrorModel
from visnav.teaching.procedures import (
    BUTTON_POSE_AND_VIEW,
    ELEVATOR_POSE,
    ROUTE,
    Rejection,
    TaughtPiece,
    TeachingContext,
    TeachingRequest,
)
from visnav.teaching.skills import FreeSpacePlanner, TraceFollower
from visnav.vision.led_tracker import LedTracker
from visnav.vision.robot_cameras import OmniCamera


# ---- LED tracking ------------------------------------------------------------------------------------
@pytest.mark.parametrize("bearing_deg, range_m", [(0.0, 1.5), (75.0, 2.5), (-120.0, 1.2), (179.5, 2.0)])
def test_led_device_bearing_and_range_from_the_omni_image(bearing_deg, range_m):
    cam = OmniCamera()
    walls = np.array(
        [[-9.0, -9.0, 9.0, -9.0], [9.0, -9.0, 9.0, 9.0], [9.0, 9.0, -9.0, 9.0], [-9.0, 9.0, -9.0, -9.0]]
    )
    pose = np.array([0.0, 0.0, 0.3])
    b = np.deg2rad(bearing_deg)
    xy = transform_points(pose, np.array([[range_m * np.cos(b), range_m * np.sin(b)]]))[0]
    img = render_omni(walls, pose, cam, PersonState(xy))
    det = LedTracker(camera=cam).detect(img)
    assert det, getattr(det, "reason", "")
    assert abs(wrap_angle(det.bearing_rad - b)) < np.deg2rad(1.5)
    assert det.range_m == pytest.approx(range_m, rel=0.15)


def test_no_led_device_is_reported():
    cam = OmniCamera()
    walls = np.array([[-5.0, -5.0, 5.0, -5.0], [5.0, -5.0, 5.0, 5.0]])
    img = render_omni(walls, np.zeros(3), cam, PersonState(np.array([2.0, 0.0]), device_visible=False))
    det = LedTracker(camera=cam).detect(img)
    assert not det and "no red" in det.reason
    with pytest.raises(ConfigError, match="omni image"):
        LedTracker(camera=cam).detect(img[:10])


# ---- planner -----------------------------------------------------------------------------------------
def test_planner_goes_straight_in_free_space_and_around_an_obstacle():
    planner = FreeSpacePlanner(radius_m=0.25)
    far = np.array([[5.0, y] for y in np.linspace(-3, 3, 61)])
    v, w = planner.command(far, [2.0, 0.0])
    assert v > 0.3 and abs(w) < 0.05
    block = np.vstack([far, [[0.8, y] for y in np.linspace(-0.3, 0.3, 13)]])
    v, w = planner.command(block, [2.0, 0.0])
    assert abs(w) > 0.2  # steers around the obstacle
    v, w = planner.command(far, [-1.0, 0.5])
    assert v == 0.0 and w > 0  # target behind-left: turn on the spot


# ---- trace following under drift -------------------------------------------------------------------
def _office_corridor_trace(b) -> np.ndarray:
    """The corridor's centreline on floor 1, from the start to the hall (world frame)."""
    from visnav.pipelines.elevator_world import _centreline_E

    line = b.to_world(_centreline_E(b.floors[0]))
    pts = [line[0]]
    for a, c in zip(line[:-1], line[1:], strict=True):
        n = int(np.ceil(np.linalg.norm(c - a) / 0.2))
        pts += list(a + (c - a) * (np.arange(1, n + 1) / n)[:, None])
    return np.asarray(pts)


def test_trace_following_reaches_the_destination_despite_odometry_drift():
    b = office_building()
    drift = EncoderErrorModel(
        left_radius_scale=1.004,
        right_radius_scale=0.996,
        turn_slip_fraction=0.03,
        yaw_noise_std_rad_per_sqrt_m=0.01,
    )
    sim = BuildingSim(b, np.random.default_rng(7), errors=drift)
    from visnav.pipelines.elevator_world import SimRobot

    robot = SimRobot(sim)
    trace = _office_corridor_trace(b)
    # the memorised trace itself was recorded with drift: bend it by 4 degrees about the start
    bent = transform_points(np.array([0.0, 0.0, np.deg2rad(4.0)]), trace - trace[0]) + trace[0]
    sim.teleport(np.array([*trace[0], np.arctan2(*(trace[1] - trace[0])[::-1])]))
    res = TraceFollower(
        planner=FreeSpacePlanner(radius_m=robot.radius_m, fov_rad=sim.scanner.fov_rad)
    ).follow(robot, bent)
    assert res, res.reason
    assert sim.bumps == 0
    odo_err = float(np.hypot(*(sim.odom[:2] - sim.pose[:2])))
    assert odo_err > 0.2  # the odometry really drifted
    assert np.hypot(*(sim.pose[:2] - trace[-1])) < 1.0


# ---- teaching procedures -------------------------------------------------------------------------------
def _context(world) -> TeachingContext:
    return TeachingContext(
        user=world.user,
        robot=world.robot,
        knowledge={},
        robot_model={},
        object_models={},
        say=lambda _: None,
        ask=world.user.answer,
    )


def test_route_taught_by_guiding_follows_the_person():
    w = make_world(office_building(), np.random.default_rng(1))
    piece = w.procedures[ROUTE].teach(
        TeachingRequest(
            "route_to_hall", ROUTE, {"floor": 1, "frame": "map:1", "from": "start", "to": "elevator_hall"}
        ),
        _context(w),
    )
    assert isinstance(piece, TaughtPiece), getattr(piece, "reason", "")
    trace = np.asarray(piece.value["waypoints_xy_m"])
    assert trace.shape[0] > 20 and piece.provenance.confidence > 0.8
    door = w.building.to_world(np.array([[0.0, 0.0]]))[0]
    assert np.hypot(*(w.sim.pose[:2] - door)) < 2.5  # brought to the elevator hall
    assert w.sim.bumps == 0


def test_elevator_pointing_rejects_a_plain_wall_then_finds_the_door():
    w = make_world(office_building(), np.random.default_rng(2), wrong_answers={"elevator_f1": ["wall"]})
    w.sim.teleport(compose(w.building.T_world_E, np.array([-1.7, 0.3, 0.1])))
    ctx = _context(w)
    req = TeachingRequest("elevator_f1", ELEVATOR_POSE, {"floor": 1})
    first = w.procedures[ELEVATOR_POSE].teach(req, ctx)
    assert isinstance(first, Rejection) and "gap" in first.reason
    second = w.procedures[ELEVATOR_POSE].teach(req, ctx)
    assert isinstance(second, TaughtPiece)
    T_map_E = np.asarray(second.value["pose"])
    T_true = compose(compose(w.sim.odom, inverse(w.sim.pose)), w.building.T_world_E)
    assert np.hypot(*(T_map_E[:2] - T_true[:2])) < 0.03


def test_button_pointing_confirmed_by_the_user_and_rejected_on_a_wall():
    w = make_world(office_building(), np.random.default_rng(3), wrong_answers={"call_button_f1": ["wall"]})
    w.sim.teleport(compose(w.building.T_world_E, np.array([-1.7, 0.3, 0.1])))
    ctx = _context(w)
    elevator = w.procedures[ELEVATOR_POSE].teach(
        TeachingRequest("elevator_f1", ELEVATOR_POSE, {"floor": 1}), ctx
    )
    req = TeachingRequest("call_button_f1", BUTTON_POSE_AND_VIEW, {"floor": 1}, {"elevator": elevator})
    first = w.procedures[BUTTON_POSE_AND_VIEW].teach(req, ctx)
    assert isinstance(first, Rejection)
    piece = w.procedures[BUTTON_POSE_AND_VIEW].teach(req, ctx)
    assert isinstance(piece, TaughtPiece), getattr(piece, "reason", "")
    true = w.building.button("call_up_f1").centre_E
    assert np.linalg.norm(np.asarray(piece.value["xyz_m"]) - true) < 0.03
    assert abs(wrap_angle(piece.value["normal_rad"] - np.pi)) < 0.1
    assert np.asarray(piece.value["template"]).shape == (32, 32)


# ---- a whole trip through the teaching engine ---------------------------------------------------------
def _engine(world, store):
    from visnav.teaching.engine import TeachingEngine, default_registry
    from visnav.teaching.model import load_task_model, resolve_model_path

    model = load_task_model(resolve_model_path("take_elevator"))
    return TeachingEngine(
        model,
        default_registry(world.procedures),
        user=world.user,
        executor=world.executor,
        store=store,
        robot=world.robot,
    )


def test_taught_trip_to_floor_two_and_a_second_run_without_questions():
    from visnav.teaching.store import KnowledgeStore

    w = make_world(office_building(), np.random.default_rng(0))
    store = KnowledgeStore(":memory:")
    first = _engine(w, store).run()
    assert first.success, first.reason
    assert w.sim.floor == 2
    assert first.queries_asked >= 4
    second = _engine(w, store).run()
    assert second.success, second.reason
    assert second.queries_asked == 0
    assert w.sim.floor == 2 and np.hypot(*(w.sim.pose[:2] - w.building.goal_xy_world(2))) < 1.2


def test_a_button_that_does_not_light_is_re_taught():
    from visnav.teaching.store import KnowledgeStore

    w = make_world(
        office_building(), np.random.default_rng(0), wrong_answers={"call_button_f1": ["dead_button"]}
    )
    result = _engine(w, KnowledgeStore(":memory:")).run()
    assert result.success, result.reason
    assert any("fire_service" in line for line in w.user.log)
    assert any("did not light" in f for f in result.failures)


@pytest.mark.parametrize("scales, found", [((1.0,), False), ((1.0, 2.0), True)])
def test_button_search_widens_when_the_pointing_misses_the_stated_area(scales, found):
    """Regression (randomised trial 18, seed 0): a pointing error larger than the stated radius left the
    call button outside the searched window three times in a row; the window now widens when empty."""
    import dataclasses

    from visnav.teaching.dialogue import POINT_AREA

    w = make_world(office_building(), np.random.default_rng(3), pointing_error_m=0.0)
    w.sim.teleport(compose(w.building.T_world_E, np.array([-1.7, 0.3, 0.1])))
    ctx = _context(w)
    elevator = w.procedures[ELEVATOR_POSE].teach(
        TeachingRequest("elevator_f1", ELEVATOR_POSE, {"floor": 1}), ctx
    )
    true = w.building.button("call_up_f1").centre_E
    along_E = np.array([0.0, -np.sign(true[1]) * 0.27])  # along the wall towards the door: off the area

    def ask(query):
        answer = w.user.answer(query)
        if query.kind != POINT_AREA:
            return answer
        # a point given in the robot frame (as typed or scripted), off the button by along_E
        w.sim.stop_guide()  # the simulated user's gesture is not used here
        p = transform_points(inverse(w.sim.pose), w.building.to_world((true[:2] + along_E)[None, :]))[0]
        return dataclasses.replace(
            answer,
            gesture=False,
            point_xy_m=(float(p[0]), float(p[1])),
            height_m=float(true[2]),
            frame="robot",
        )

    ctx = dataclasses.replace(ctx, ask=ask)
    proc = dataclasses.replace(w.procedures[BUTTON_POSE_AND_VIEW], search_scales=scales)
    req = TeachingRequest("call_button_f1", BUTTON_POSE_AND_VIEW, {"floor": 1}, {"elevator": elevator})
    piece = proc.teach(req, ctx)
    assert isinstance(piece, TaughtPiece) == found, getattr(piece, "reason", "")
    if found:
        assert np.linalg.norm(np.asarray(piece.value["xyz_m"]) - true) < 0.03


def test_scan_alignment_recovers_the_relative_pose_from_a_poor_guess():
    """The keyframe re-anchoring of the trace follower (regression: randomised trials 38 (seed 0) ended
    1.7 m from the goal because odometry drift of the second run added to that of the teaching run)."""
    from visnav.pipelines.elevator_world import SimRobot
    from visnav.teaching.skills import align_scan, scan_points

    b = office_building()
    sim = BuildingSim(b, np.random.default_rng(5))
    robot = SimRobot(sim)
    a = compose(b.T_world_E, np.array([-1.8, -0.6, 0.3]))
    sim.teleport(a)
    ref = scan_points(robot)
    truth = np.array([0.35, -0.2, 0.12])  # the second pose in the first one's frame
    sim.teleport(compose(a, truth))
    cur = scan_points(robot)
    fit = align_scan(ref, cur, truth + np.array([-0.25, 0.2, -0.1]))
    assert fit is not None
    T, inliers, rms = fit
    assert np.hypot(*(T[:2] - truth[:2])) < 0.03 and abs(wrap_angle(T[2] - truth[2])) < 0.01
    assert inliers > 0.8 and rms < 0.03
    assert align_scan(ref[:10], cur, truth) is None  # too few points: no answer rather than a guess


def test_trace_keyframes_undo_the_drift_of_both_runs():
    """Keyframes (scans kept while guided, at the drifted poses of the teaching run) bring the follower to
    the true end of the route although the trace is bent and this run's odometry drifts as well."""
    from visnav.pipelines.elevator_world import SimRobot
    from visnav.teaching.skills import scan_points

    b = office_building()
    trace = _office_corridor_trace(b)
    bend = compose(
        np.array([*trace[0], 0.0]),
        compose(np.array([0.0, 0.0, np.deg2rad(6.0)]), np.array([*-trace[0], 0.0])),
    )
    bent = transform_points(bend, trace)
    heading = np.arctan2(*np.diff(trace, axis=0)[:, ::-1].T)
    sim = BuildingSim(b, np.random.default_rng(8))
    robot = SimRobot(sim)
    keyframes = []
    for i in [*range(0, trace.shape[0] - 1, 5), trace.shape[0] - 1]:
        true_pose = np.array([*trace[i], heading[min(i, heading.size - 1)]])
        sim.teleport(true_pose)
        keyframes.append((compose(bend, true_pose), scan_points(robot)))
    drift = EncoderErrorModel(left_radius_scale=1.006, right_radius_scale=0.994, turn_slip_fraction=0.03)
    sim = BuildingSim(b, np.random.default_rng(7), errors=drift)
    robot = SimRobot(sim)
    sim.teleport(np.array([*trace[0], heading[0]]))
    follower = TraceFollower(planner=FreeSpacePlanner(radius_m=robot.radius_m, fov_rad=sim.scanner.fov_rad))
    res = follower.follow(robot, bent, keyframes=keyframes)
    assert res, res.reason
    assert res.n_anchors >= len(keyframes) // 2
    assert np.hypot(*(sim.pose[:2] - trace[-1])) < 0.3
