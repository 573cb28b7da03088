"""Tests of visnav.sim: kinematics, odometry errors, scanner geometry, driver, living-room scenario."""

from __future__ import annotations

import dataclasses
import subprocess
import sys

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from visnav.errors import ConfigError
from visnav.geometry import angle_diff, ray_segment_intersection
from visnav.sensors import OdometryLog
from visnav.sim import (
    LIVING_ROOM_TEXTURES,
    DiffDriveParams,
    DriverConfig,
    EncoderErrorModel,
    Furniture,
    LivingRoomScenario,
    RangeScanner,
    SimulationConfig,
    VisualObject,
    WaypointDriver,
    World,
    advance_pose,
    arc_step,
    body_to_wheel,
    encoder_increments,
    living_room_waypoints,
    living_room_world,
    run_living_room,
    simulate,
    wheel_to_body,
)


def dead_reckon(odometry: OdometryLog, pose0: np.ndarray) -> np.ndarray:
    """Independent exact-arc integration of an odometry log: poses of shape (N, 3), theta unwrapped."""
    dt = np.diff(odometry.t_s)
    ds = odometry.v_mps[:-1] * dt
    dth = odometry.omega_radps[:-1] * dt
    theta = pose0[2] + np.concatenate([[0.0], np.cumsum(dth)])
    th0 = theta[:-1]
    # chord of the arc: length 2 R sin(dth/2) = ds * sinc(dth / (2 pi)), direction th0 + dth / 2
    chord = ds * np.sinc(dth / (2.0 * np.pi))
    x = pose0[0] + np.concatenate([[0.0], np.cumsum(chord * np.cos(th0 + 0.5 * dth))])
    y = pose0[1] + np.concatenate([[0.0], np.cumsum(chord * np.sin(th0 + 0.5 * dth))])
    return np.column_stack([x, y, theta])


@pytest.fixture(scope="module")
def living_room_run():
    return run_living_room(seed=0, laps=3)


# --------------------------------------------------------------------------------------------- robot


@settings(max_examples=50, deadline=None)
@given(
    ds=st.floats(-2.0, 2.0),
    dth=st.floats(-3.0, 3.0),
    theta0=st.floats(-np.pi, np.pi),
)
def test_arc_step_halves_compose_to_whole(ds, dth, theta0):
    pose0 = np.array([0.3, -1.2, theta0])
    whole = arc_step(pose0, ds, dth)
    halves = arc_step(arc_step(pose0, 0.5 * ds, 0.5 * dth), 0.5 * ds, 0.5 * dth)
    np.testing.assert_allclose(whole[:2], halves[:2], atol=1e-12)
    assert abs(angle_diff(whole[2], halves[2])) < 1e-12


def test_arc_step_matches_circle_and_straight_line():
    v, w, t = 0.4, 0.5, 3.0
    pose = arc_step(np.zeros(3), v * t, w * t)
    radius = v / w
    expected = [radius * np.sin(w * t), radius * (1 - np.cos(w * t)), w * t]
    np.testing.assert_allclose(pose, expected, atol=1e-14)
    np.testing.assert_allclose(arc_step([1.0, 2.0, np.pi / 2], 1.5, 0.0), [1.0, 3.5, np.pi / 2], atol=1e-14)
    # tiny turns take the smooth limit, no division by zero
    np.testing.assert_allclose(arc_step(np.zeros(3), 1.0, 1e-300), [1.0, 0.0, 0.0], atol=1e-15)
    # broadcasting: one pose, many increments
    assert arc_step(np.zeros(3), np.ones(5), np.linspace(0, 1, 5)).shape == (5, 3)


@settings(max_examples=30, deadline=None)
@given(v=st.floats(-1.0, 1.0), w=st.floats(-3.0, 3.0))
def test_wheel_body_round_trip(v, w):
    p = DiffDriveParams(wheel_radius_m=0.04, track_m=0.35)
    wl, wr = body_to_wheel(v, w, p)
    v2, w2 = wheel_to_body(wl, wr, p)
    assert v2 == pytest.approx(v, abs=1e-12) and w2 == pytest.approx(w, abs=1e-12)


def test_advance_pose_full_circle_returns_to_start():
    p = DiffDriveParams()
    wl, wr = body_to_wheel(0.3, 0.5, p)
    pose = np.array([1.0, 1.0, 0.2])
    for _ in range(40):
        pose = advance_pose(pose, wl, wr, 2 * np.pi / 0.5 / 40, p)
    np.testing.assert_allclose(pose, [1.0, 1.0, 0.2], atol=1e-12)


# ------------------------------------------------------------------------------------------ odometry


def test_ideal_error_model_reproduces_truth():
    scenario = dataclasses.replace(LivingRoomScenario(), encoder_errors=EncoderErrorModel.ideal())
    run = run_living_room(seed=5, laps=1, scenario=scenario)
    gt = run.ground_truth.poses
    dr = dead_reckon(run.odometry, gt[0])
    np.testing.assert_allclose(dr[:, :2], gt[:, :2], atol=1e-9)
    assert np.max(np.abs(angle_diff(dr[:, 2], gt[:, 2]))) < 1e-9


def test_default_error_model_rotates_map_about_80_degrees(living_room_run):
    """Seed 001, Fig. 6: odometry alone rotates the map by about 80 deg during the 3 laps."""
    run = living_room_run
    gt = run.ground_truth.poses
    dr = dead_reckon(run.odometry, gt[0])
    heading_error_deg = np.rad2deg(dr[-1, 2] - np.unwrap(gt[:, 2])[-1])
    print(f"heading error after 3 laps: {heading_error_deg:.1f} deg")
    assert 60.0 < heading_error_deg < 100.0
    # the truth closes its loops; the dead-reckoned position ends far away
    assert np.linalg.norm(gt[-1, :2] - gt[0, :2]) < 0.5
    assert np.linalg.norm(dr[-1, :2] - gt[-1, :2]) > 2.0


def test_error_model_signs_and_quantisation():
    p = DiffDriveParams()
    dphi = np.full(10, 2.0)  # straight ahead by the wheel angles
    # a larger left wheel drives the true robot to the right while the encoders report straight
    ds, dth = EncoderErrorModel(left_radius_scale=1.01).true_increments(dphi, dphi, p)
    assert np.all(dth < 0) and np.all(ds > p.wheel_radius_m * 2.0)
    # turn slip: the robot turns less than its wheels say
    wl, wr = body_to_wheel(0.0, 1.0, p)
    _, dth_true = EncoderErrorModel(turn_slip_fraction=0.1).true_increments(wl, wr, p)
    assert dth_true == pytest.approx(0.9)
    # encoder ticks: the cumulative reading stays within one tick of the true wheel angle
    rng = np.random.default_rng(1)
    dl, dr = rng.uniform(0, 0.3, 200), rng.uniform(0, 0.3, 200)
    errors = EncoderErrorModel(ticks_per_rev=1000)
    ds_q, dth_q = encoder_increments(dl, dr, p, errors)
    ds_exact, _ = encoder_increments(dl, dr, p, EncoderErrorModel())
    tick_m = 2 * np.pi / 1000 * p.wheel_radius_m
    assert np.all(np.abs(np.cumsum(ds_q) - np.cumsum(ds_exact)) <= tick_m)


# ------------------------------------------------------------------------------------------- scanner


def _square_room(side: float = 4.0) -> World:
    return World.box(side, side)


def test_scan_facing_wall_is_d_over_cos():
    scanner = RangeScanner(max_range_m=10.0, fov_rad=np.pi / 2, angular_resolution_rad=np.deg2rad(1.0))
    ranges = scanner.scan(_square_room().obstacle_segments(), [2.0, 2.0, 0.0])
    a = scanner.angles_rad
    assert a.shape == (91,) and scanner.n_beams == 91
    np.testing.assert_allclose(ranges, 2.0 / np.cos(a), rtol=1e-12)
    # a sensor 0.1 m ahead of the robot sees the wall 0.1 m closer
    ahead = RangeScanner(max_range_m=10.0, fov_rad=np.pi / 2, T_robot_sensor=np.array([0.1, 0.0, 0.0]))
    np.testing.assert_allclose(ahead.scan(_square_room().obstacle_segments(), [2.0, 2.0, 0.0]),
                               1.9 / np.cos(a), rtol=1e-12)


@settings(max_examples=40, deadline=None)
@given(
    x=st.floats(0.1, 3.9),
    y=st.floats(0.1, 3.9),
    theta=st.floats(-np.pi, np.pi),
)
def test_scan_in_square_room_matches_analytic_box(x, y, theta):
    side = 4.0
    scanner = RangeScanner(max_range_m=100.0, fov_rad=2 * np.pi, angular_resolution_rad=np.deg2rad(2.0))
    ranges = scanner.scan(_square_room(side).obstacle_segments(), [x, y, theta])
    phi = theta + scanner.angles_rad
    c, s = np.cos(phi), np.sin(phi)
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        tx = np.where(c > 1e-12, (side - x) / c, np.where(c < -1e-12, -x / c, np.inf))
        ty = np.where(s > 1e-12, (side - y) / s, np.where(s < -1e-12, -y / s, np.inf))
    np.testing.assert_allclose(ranges, np.minimum(tx, ty), rtol=1e-9)
    assert scanner.n_beams == 180


def test_scan_range_limits_give_inf():
    seg = World.box(10.0, 10.0).obstacle_segments()
    short = RangeScanner(max_range_m=3.0, fov_rad=2 * np.pi)
    assert np.all(np.isinf(short.scan(seg, [5.0, 5.0, 0.0])))
    mid = RangeScanner(max_range_m=6.0, fov_rad=2 * np.pi)
    r = mid.scan(seg, [5.0, 5.0, 0.3])
    truth = ray_segment_intersection([5.0, 5.0], 0.3 + mid.angles_rad, seg)
    assert np.array_equal(np.isfinite(r), truth <= 6.0)
    assert np.any(np.isinf(r)) and np.any(np.isfinite(r))
    near = RangeScanner(max_range_m=6.0, min_range_m=0.5, fov_rad=np.pi / 4)
    assert np.all(np.isinf(near.scan(seg, [9.7, 5.0, 0.0])))


def test_scan_noise_std_is_recovered():
    seg = _square_room().obstacle_segments()
    pose = np.array([1.0, 1.5, 0.4])
    rng = np.random.default_rng(7)
    for std_m, fraction in [(0.05, 0.0), (0.0, 0.02)]:
        noisy = RangeScanner(max_range_m=10.0, fov_rad=2 * np.pi, range_noise_std_m=std_m,
                             range_noise_fraction=fraction)
        truth = dataclasses.replace(noisy, range_noise_std_m=0.0, range_noise_fraction=0.0).scan(seg, pose)
        scans = noisy.scan_many(seg, np.tile(pose, (100, 1)), rng)  # (100, 360)
        z = (scans - truth) / (std_m + fraction * truth)
        assert abs(z.mean()) < 0.02
        assert z.std() == pytest.approx(1.0, abs=0.02)


def test_noisy_scanner_needs_rng():
    with pytest.raises(ConfigError, match="Generator"):
        RangeScanner(range_noise_std_m=0.01).scan(_square_room().obstacle_segments(), [2.0, 2.0, 0.0])


def test_scan_log_of_a_run(living_room_run):
    run = living_room_run
    scans = run.scans
    assert len(scans) == len(run.ground_truth)  # one scan per 100 ms step
    assert scans.ranges_m.shape == (len(scans), run.config.scanner.n_beams)
    assert scans.max_range_m == 4.0
    finite = np.isfinite(scans.ranges_m)
    assert 0.3 < finite.mean() < 1.0
    assert np.all(scans.ranges_m[finite] >= 0.0)
    # scans agree with noise-free ray casting from the true poses within the noise
    k = np.arange(0, len(scans), 97)
    clean = dataclasses.replace(run.config.scanner, range_noise_std_m=0.0, range_noise_fraction=0.0)
    truth = clean.scan_many(run.world.obstacle_segments(), run.ground_truth.poses[k])
    both = np.isfinite(truth) & np.isfinite(scans.ranges_m[k])
    resid = scans.ranges_m[k][both] - truth[both]
    assert np.max(np.abs(resid)) < 6 * (0.02 + 0.01 * 4.0)
    np.testing.assert_allclose(scans.T_robot_sensor, [0.1, 0.0, 0.0])


# -------------------------------------------------------------------------------------------- driver


def test_driver_completes_laps_in_free_space(living_room_run):
    run = living_room_run
    assert run.laps_completed == 3
    xy = run.ground_truth.xy
    radius = run.config.robot.robot_radius_m
    assert np.all(run.world.is_free(xy, clearance_m=radius))
    assert run.world.clearance(xy).min() > radius
    # ends at the start waypoint, after ~3 x 21 m
    wp = living_room_waypoints()
    assert np.linalg.norm(xy[-1] - wp[0]) <= run.config.driver.switch_radius_m
    assert 55.0 < run.ground_truth.path_length_m() < 70.0
    # heading turned three times round (counter-clockwise)
    turned = np.unwrap(run.ground_truth.poses[:, 2])[-1] - run.ground_truth.poses[0, 2]
    assert turned == pytest.approx(6 * np.pi, abs=0.3)
    # speed limits hold
    v, w = wheel_to_body(run.wheel_speed_cmd_radps[:, 0], run.wheel_speed_cmd_radps[:, 1], run.config.robot)
    assert np.all(v <= run.config.driver.max_speed_mps + 1e-12) and np.all(v >= 0)
    assert np.all(np.abs(w) <= run.config.driver.max_yaw_rate_radps + 1e-12)


def test_driver_is_deterministic_and_counts_laps():
    square = np.array([[0.0, 0.0], [2.0, 0.0], [2.0, 2.0], [0.0, 2.0]])
    cfg = SimulationConfig(dt_s=0.1, driver=DriverConfig(laps=2))
    world = World.box(4.0, 4.0)
    a = simulate(world, square + 1.0, cfg, np.random.default_rng(0))
    b = simulate(world, square + 1.0, cfg, np.random.default_rng(99))  # no noise anywhere: same run
    assert a.laps_completed == 2
    np.testing.assert_array_equal(a.ground_truth.poses, b.ground_truth.poses)
    d = WaypointDriver(square, DriverConfig(laps=1))
    np.testing.assert_allclose(d.start_pose(), [0.0, 0.0, 0.0])
    v, w = d.command([0.0, 0.0, np.pi])  # target behind: turn on the spot
    assert v == pytest.approx(0.0) and abs(w) == pytest.approx(0.8)


def test_max_duration_stops_an_unfinished_run():
    cfg = SimulationConfig(max_duration_s=5.0)
    run = simulate(World.box(10.0, 10.0), [[1.0, 1.0], [9.0, 1.0], [9.0, 9.0]], cfg, np.random.default_rng(0))
    assert run.laps_completed == 0 and len(run.ground_truth) == 51


# ---------------------------------------------------------------------------------- scenario & world


def test_same_seed_same_result_different_seed_different():
    a = run_living_room(seed=3, laps=1)
    b = run_living_room(seed=3, laps=1)
    c = run_living_room(seed=4, laps=1)
    for x, y in [(a.ground_truth.poses, b.ground_truth.poses), (a.odometry.v_mps, b.odometry.v_mps),
                 (a.odometry.omega_radps, b.odometry.omega_radps), (a.scans.ranges_m, b.scans.ranges_m)]:
        np.testing.assert_array_equal(x, y)
    n = min(len(a.ground_truth), len(c.ground_truth))
    assert not np.array_equal(a.ground_truth.poses[:n], c.ground_truth.poses[:n])
    m = min(len(a.scans), len(c.scans))
    assert not np.array_equal(a.scans.ranges_m[:m], c.scans.ranges_m[:m])


def test_scanner_settings_do_not_change_the_trajectory():
    base = LivingRoomScenario()
    other = dataclasses.replace(base, scanner=dataclasses.replace(base.scanner, range_noise_std_m=0.1),
                                scan_every_n_steps=5)
    a = run_living_room(seed=2, laps=1, scenario=base)
    b = run_living_room(seed=2, laps=1, scenario=other)
    np.testing.assert_array_equal(a.ground_truth.poses, b.ground_truth.poses)
    assert len(b.scans) == (len(b.ground_truth) - 1) // 5 + 1
    np.testing.assert_array_equal(b.scans.t_s, b.ground_truth.t_s[::5])


def test_living_room_world_layout():
    world = living_room_world()
    np.testing.assert_array_equal(world.bounds_m, [0.0, 0.0, 8.0, 10.0])
    objects = world.visual_objects
    assert len(objects) == 12 and len(LIVING_ROOM_TEXTURES) == 12
    assert sorted(o.object_id for o in objects) == list(range(12))
    assert len({o.name for o in objects}) == 12
    assert np.all(world.contains(world.object_centres_xy()))
    assert np.all(world.is_free(world.object_centres_xy()))  # in front of walls / furniture faces
    for o in objects:
        seg = o.segment().reshape(2, 2)
        assert np.all(world.contains(seg))
        assert 0.4 <= o.width_m <= 0.6 and 0.3 <= o.centre_height_m <= 1.5
        assert o.centre_height_m - 0.5 * o.height_m > 0.0
        assert o.texture.dtype == np.uint8 and o.texture.ndim == 2 and min(o.texture.shape) >= 128
        assert o.texture.std() > 20.0  # texture-rich
        # the poster faces the room centre side
        assert np.dot(o.normal_xy, np.array([4.0, 5.0]) - o.centre_xy) > 0
        corners = o.corners_xyz()
        assert corners.shape == (4, 3) and np.all(corners[:, 2] > 0)
    tex = np.stack([o.texture.astype(float) for o in objects])
    diff = np.abs(tex[:, None] - tex[None]).mean(axis=(2, 3))
    assert np.all(diff[~np.eye(12, dtype=bool)] > 10.0)  # pairwise distinct images
    assert len(world.furniture) >= 5
    assert world.obstacle_segments().shape == (4 + sum(len(f.footprint_xy) for f in world.furniture), 4)


def test_every_poster_is_visible_from_the_loop(living_room_run):
    """Some pose of the loop sees each poster head-on enough (< 60 deg off its normal), within 4 m,
    with no obstacle taller than the poster's bottom edge in between (a 2.5D line-of-sight check)."""
    world = living_room_world()
    xy = living_room_run.ground_truth.xy[::10]
    for o in world.visual_objects:
        bottom = o.centre_height_m - 0.5 * o.height_m
        tall = [f.edges() for f in world.furniture if f.height_m > bottom]
        blockers = np.vstack([world.walls, *tall])
        to_robot = xy - o.centre_xy
        dist = np.linalg.norm(to_robot, axis=1)
        facing = to_robot @ o.normal_xy > np.cos(np.deg2rad(60.0)) * dist
        angles = np.arctan2(-to_robot[:, 1], -to_robot[:, 0])
        clear = np.array([ray_segment_intersection(p, [a], blockers)[0] >= d - 1e-6
                          for p, a, d in zip(xy, angles, dist, strict=True)])
        assert np.any(facing & (dist < 4.0) & clear), o.name


def test_textures_are_read_only_and_shared():
    a, b = living_room_world(), living_room_world()
    assert a.visual_objects[0].texture is b.visual_objects[0].texture
    with pytest.raises(ValueError):
        a.visual_objects[0].texture[0, 0] = 1


def test_sim_imports_no_higher_layer():
    code = (
        "import sys, visnav.sim; "
        "bad = [m for m in sys.modules if m.split('.')[:2] in "
        "(['visnav', 'eval'], ['visnav', 'estimation'], ['visnav', 'cli'])]; print(bad)"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]"


# --------------------------------------------------------------------------------------------- config


@pytest.mark.parametrize(
    ("make", "field"),
    [
        (lambda: DiffDriveParams(wheel_radius_m=-3.0), r"wheel_radius_m \(-3.0\)"),
        (lambda: DiffDriveParams(track_m=0.0), "track_m"),
        (lambda: DiffDriveParams(robot_radius_m=float("nan")), "robot_radius_m"),
        (lambda: EncoderErrorModel(left_radius_scale=0.0), "left_radius_scale"),
        (lambda: EncoderErrorModel(track_scale=-1.0), "track_scale"),
        (lambda: EncoderErrorModel(turn_slip_fraction=1.0), "turn_slip_fraction"),
        (lambda: EncoderErrorModel(yaw_drift_rad_per_m=float("inf")), "yaw_drift_rad_per_m"),
        (lambda: EncoderErrorModel(distance_noise_std_m_per_sqrt_m=-0.1), "distance_noise_std_m_per_sqrt_m"),
        (lambda: EncoderErrorModel(yaw_noise_std_rad_per_sqrt_m=-0.1), "yaw_noise_std_rad_per_sqrt_m"),
        (lambda: EncoderErrorModel(ticks_per_rev=0), "ticks_per_rev"),
        (lambda: RangeScanner(max_range_m=-3.0), r"max_range_m \(-3.0\) must be"),
        (lambda: RangeScanner(fov_rad=7.0), "fov_rad"),
        (lambda: RangeScanner(angular_resolution_rad=0.0), "angular_resolution_rad"),
        (lambda: RangeScanner(min_range_m=5.0, max_range_m=4.0), "min_range_m"),
        (lambda: RangeScanner(range_noise_std_m=-0.01), "range_noise_std_m"),
        (lambda: RangeScanner(T_robot_sensor=np.zeros(2)), "T_robot_sensor"),
        (lambda: DriverConfig(max_speed_mps=0.0), "max_speed_mps"),
        (lambda: DriverConfig(max_yaw_rate_radps=-1.0), "max_yaw_rate_radps"),
        (lambda: DriverConfig(switch_radius_m=0.0), "switch_radius_m"),
        (lambda: DriverConfig(laps=0), "laps"),
        (lambda: SimulationConfig(dt_s=0.0), "dt_s"),
        (lambda: SimulationConfig(scan_every_n_steps=0), "scan_every_n_steps"),
        (lambda: SimulationConfig(max_duration_s=-1.0), "max_duration_s"),
        (lambda: World(bounds_m=np.array([0.0, 0.0, -1.0, 1.0]), walls=np.zeros((0, 4))), "bounds_m"),
        (lambda: Furniture(name="x", footprint_xy=np.zeros((2, 2)), height_m=1.0), "footprint_xy"),
        (lambda: VisualObject(object_id=0, name="p", centre_xy=np.zeros(2), normal_rad=0.0, width_m=0.5,
                              height_m=0.4, centre_height_m=1.0, texture=np.zeros((8, 8))), "texture"),
        (lambda: VisualObject(object_id=0, name="p", centre_xy=np.zeros(2), normal_rad=0.0, width_m=-0.5,
                              height_m=0.4, centre_height_m=1.0, texture=np.zeros((8, 8), np.uint8)),
         "width_m"),
        (lambda: WaypointDriver(np.zeros((1, 2)), DriverConfig()), "waypoints"),
    ],
)
def test_bad_config_raises_config_error_naming_the_field(make, field):
    with pytest.raises(ConfigError, match=field):
        make()


def test_configs_are_keyword_only_and_frozen():
    with pytest.raises(TypeError):
        DiffDriveParams(0.05)  # type: ignore[misc]
    with pytest.raises(dataclasses.FrozenInstanceError):
        DiffDriveParams().track_m = 1.0  # type: ignore[misc]


def test_simulate_rejects_a_non_generator():
    with pytest.raises(ConfigError, match="Generator"):
        simulate(World.box(4.0, 4.0), [[1.0, 1.0], [3.0, 1.0]], SimulationConfig(), 0)  # type: ignore[arg-type]
