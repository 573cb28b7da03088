"""Localisation models (Jacobians vs finite differences), matching, and the Table 1 scenario from pixels."""

from __future__ import annotations

import numpy as np
import pytest

from visnav.estimation.models import MeasurementModel
from visnav.localization.association import Pairing, jcbb
from visnav.localization.localizer import RoughMapLocalizer
from visnav.localization.models import CornerModel, VanishingPointModel, WallModel
from visnav.maps.rough_map import load_example_map
from visnav.vision.stereo import StereoCamera

CAM = StereoCamera(focal_px=457.0, baseline_m=0.5, cx_px=319.5, cy_px=239.5, width_px=640, height_px=480)


def _numeric(f, x, eps=1e-6):
    cols = []
    for i in range(len(x)):
        d = np.zeros_like(x)
        d[i] = eps
        cols.append((f(x + d) - f(x - d)) / (2 * eps))
    return np.column_stack(cols)


def _models():
    c = np.array([-22.0, 2.0])
    yield WallModel(
        focal_px=457.0, baseline_m=0.5, theta_b_rad=0.26, rho0_m=-4.8, centroid_xy=c, cov=np.eye(2)
    )
    yield VanishingPointModel(sigma_rad=0.01)
    yield CornerModel(
        focal_px=457.0,
        baseline_m=0.5,
        cx_px=319.5,
        corner_rel_xy=np.array([9.0, -2.7]),
        centroid_xy=c,
        cov=np.eye(2),
    )


@pytest.mark.parametrize("model", list(_models()), ids=lambda m: type(m).__name__)
def test_jacobians_match_finite_differences(model, rng):
    assert isinstance(model, MeasurementModel)
    for _ in range(5):
        robot = np.array([-2.0, -14.0, np.deg2rad(140.0)]) + rng.normal(0, [1.0, 1.0, 0.1])
        lm = rng.normal(0, [0.5, 0.5, 0.02])
        H_r, H_l = model.jacobians(robot, lm)
        np.testing.assert_allclose(
            H_r, _numeric(lambda x, lm=lm: model.predict(x, lm), robot), rtol=1e-5, atol=1e-8
        )
        np.testing.assert_allclose(
            H_l, _numeric(lambda x, r=robot: model.predict(r, x), lm), rtol=1e-5, atol=1e-8
        )


def test_wall_model_is_the_disparity_line_of_the_plane():
    """A wall 10 m straight ahead (theta_b = 90 deg) has alpha = f b / 10 and beta = 0."""
    m = WallModel(
        focal_px=CAM.focal_px,
        baseline_m=CAM.baseline_m,
        theta_b_rad=np.pi / 2,
        rho0_m=-10.0,
        centroid_xy=np.zeros(2),
        cov=np.eye(2),
    )
    z = m.predict(np.zeros(3), None)
    np.testing.assert_allclose(z, [CAM.fb / 10.0, 0.0], atol=1e-12)


def test_vanishing_point_model_recovers_heading():
    theta, theta_b = np.deg2rad(140.0), np.deg2rad(15.0)
    psi = theta_b - theta  # wall direction in the robot frame
    theta_vp = np.arctan2(np.cos(psi), -np.sin(psi)) % np.pi  # atan2(f, u_vp - cx) with u_vp = -f tan(psi)
    z = VanishingPointModel.measurement(theta_b, theta_vp)
    m = VanishingPointModel(sigma_rad=0.01)
    assert abs(m.residual(z, m.predict(np.array([0, 0, theta]), None))[0]) < 1e-12


def test_matching_drops_unmatched_observations():
    from visnav.vision.walls import WallObservation

    rough = load_example_map()
    loc = RoughMapLocalizer(rough, CAM)
    true = np.array([-2.0, -14.0, np.deg2rad(140.0)])
    loc.start(true, np.diag([0.5, 0.5, 0.01]))
    w = loc.visible_walls(true)[0]
    cand = loc._wall_candidate(w, np.zeros(2), np.eye(2), CAM)
    z = cand.make(true).predict(true, None)
    good = WallObservation(
        alpha=z[0], beta=z[1], cov=np.diag([0.05, 1e-6]), u_min=-10, u_max=10, n_inliers=50
    )
    bogus = WallObservation(
        alpha=60.0, beta=0.5, cov=np.diag([0.05, 1e-6]), u_min=-10, u_max=10, n_inliers=50
    )
    up = loc.update_walls([good, bogus])
    assert (up.n_observed, up.n_matched, up.n_dropped) == (2, 1, 1)
    assert up.matches[0][1] == w.wall_id
    assert loc.dropped["wall"] == 1
    assert np.all(np.sqrt(np.diag(loc.pose_cov)) <= np.sqrt([0.5, 0.5, 0.01]))


def test_table1_scenario_from_pixels_reaches_the_papers_std():
    from visnav.pipelines.localize import PAPER_FINAL_STD, TABLE1_POSE, table1_scenario

    true = np.array([TABLE1_POSE[0], TABLE1_POSE[1], np.deg2rad(TABLE1_POSE[2])])
    prior = true + np.array([3.0, -2.0, np.deg2rad(-4.0)])  # well inside the 10 m / 10 deg prior
    res = table1_scenario(np.random.default_rng(7), prior_mean=prior)
    stds = [r.std for r in res.records]
    assert [r.label for r in res.records] == [
        "initial",
        "walls",
        "vanishing point 1",
        "vanishing point 2",
        "corner",
    ]
    np.testing.assert_allclose(stds[0], [10.0, 10.0, np.deg2rad(10.0)])
    final = stds[-1]
    assert final[0] <= PAPER_FINAL_STD[0] and final[1] <= PAPER_FINAL_STD[1]
    assert np.rad2deg(final[2]) <= PAPER_FINAL_STD[2]
    assert all(np.all(b <= a + 1e-12) for a, b in zip(stds, stds[1:], strict=False))  # information only adds
    assert res.counts["wall"][0] >= 2 and res.counts["corner"][0] >= 1
    assert res.inside_95
    # each row is recorded right after its own update: the paired corner narrows the std along the wall
    assert stds[4][1] < 0.9 * stds[3][1]


# ----------------------------------------------------------------------------- joint association
def _synthetic_corner_walls(loc, rough, true):
    """Noise-free wall observations of B1's two walls at the Table-1 pose (their column spans too)."""
    from types import SimpleNamespace

    out = []
    for wid, n in ((0, 200), (1, 100)):
        w = rough.walls[wid]
        cov = np.diag([0.1**2, 0.0005**2])
        z = loc._wall_candidate(w, np.zeros(2), cov, CAM).make(true).predict(true, np.zeros(3))
        pts = w.p1_xy + np.linspace(0, 1, 50)[:, None] * (w.p2_xy - w.p1_xy)
        cxy = loc._camera_xy(true, pts)
        u = -CAM.focal_px * cxy[cxy[:, 0] > 0.5, 1] / cxy[cxy[:, 0] > 0.5, 0]
        u = u[np.abs(u) < CAM.cx_px]
        out.append(SimpleNamespace(alpha=z[0], beta=z[1], cov=cov, u_min=u.min(), u_max=u.max(), n_inliers=n))
    return out


def test_jcbb_picks_the_right_building_where_greedy_matching_does_not():
    """Wide prior, mean 5.4 m and 8.6 deg off: nearest-neighbour matching pairs the corner's walls with
    the wrong map walls; joint compatibility + iterated EKF finds B1's walls 0 and 1 and the pose."""
    rough = load_example_map()
    true = np.array([-2.0, -14.0, np.deg2rad(140.0)])
    P0 = np.diag([100.0, 100.0, np.deg2rad(10.0) ** 2])
    prior = true + np.array([-1.99, -5.04, 0.15])
    walls = _synthetic_corner_walls(RoughMapLocalizer(rough, CAM), rough, true)

    greedy = RoughMapLocalizer(rough, CAM)
    greedy.start(prior, P0)
    up = greedy.update_walls(walls)
    assert sorted(m[1] for m in up.matches) != [0, 1]
    assert np.hypot(*(greedy.pose[:2] - true[:2])) > 3.0

    joint = RoughMapLocalizer(rough, CAM)
    joint.start(prior, P0)
    a = joint.associate(walls)
    assert [p.feature_id for p in a.walls] == [0, 1]
    assert a.hypothesis.n_paired == 2 and a.hypothesis.result.d2 < 9.21
    res = joint.apply("wall", a.walls, start=a.solution)
    assert res.n_matched == 2
    e = joint.pose[:2] - true[:2]
    assert np.hypot(*e) < 0.5
    assert e @ np.linalg.solve(joint.pose_cov[:2, :2], e) < 5.99  # inside the 95% ellipse


class _PointFeature:
    """``z = robot_xy + offset_xy - c``: a map point ``c`` seen in the robot's position (linear)."""

    dim, landmark_dim = 2, 3

    def __init__(self, c):
        self.c = np.asarray(c, dtype=float)

    def predict(self, robot, landmark):
        lm = np.zeros(3) if landmark is None else landmark
        return robot[:2] + lm[:2] - self.c

    def jacobians(self, robot, landmark):
        return np.hstack([np.eye(2), np.zeros((2, 1))]), np.hstack([np.eye(2), np.zeros((2, 1))])

    def residual(self, z, z_pred):
        return z - z_pred

    def noise_cov(self):
        return 0.01 * np.eye(2)


def test_jcbb_ranks_only_admissible_candidates_for_its_places():
    """Four map features nearer the prediction than the true one are vetoed by the geometric test:
    with ``max_candidates`` 4 they must not take the four places and leave the true feature out."""
    x0, P0 = np.zeros(6), np.diag([1.0, 1.0, 1e-4, 1e-6, 1e-6, 1e-6])
    z = np.zeros(2)
    features = [(0.1 * k, 0.0) for k in range(1, 5)] + [(1.5, 0.0)]  # the last: the true one
    models = [_PointFeature(c) for c in features]
    row = [Pairing(0, k, 0, z, lambda pose, m=m: m, "wall") for k, m in enumerate(models)]
    hyp = jcbb(x0, P0, {0: 3}, [row], max_candidates=4, admissible=lambda p, r: p.feature_id == 4)
    assert hyp.pairings[0] is not None and hyp.pairings[0].feature_id == 4
    assert np.allclose(hyp.result.x[:2], [1.5, 0.0], atol=0.05)


def test_iterated_update_equals_ekf_for_a_linear_model_and_beats_it_when_nonlinear():
    from visnav.localization.association import Pairing, iterated_update

    rough = load_example_map()
    loc = RoughMapLocalizer(rough, CAM)
    true = np.array([-2.0, -14.0, np.deg2rad(140.0)])
    walls = _synthetic_corner_walls(loc, rough, true)
    vp = VanishingPointModel(sigma_rad=0.01)
    x0 = np.concatenate([true + [0.0, 0.0, 0.1], np.zeros(3)])
    P0 = np.diag([1.0, 1.0, 0.04, 1.0, 1.0, 1e-3])
    lin = [Pairing(0, 0, 0, np.array([true[2]]), lambda pose: vp, "vanishing_point")]
    r = iterated_update(x0, P0, {0: 3}, lin)
    # linear model: one Kalman step, whatever the iterations
    S = P0[2, 2] + P0[5, 5] + 0.01**2
    np.testing.assert_allclose(r.x[2], x0[2] + (P0[2, 2] / S) * (true[2] - x0[2]), atol=1e-9)
    assert r.converged
    # two walls, 10 m and 10 deg off: the iterated solution lands on the truth, one EKF step does not
    x0 = np.concatenate([true + [4.0, -3.0, np.deg2rad(10.0)], np.zeros(3)])
    P0 = np.diag([100.0, 100.0, np.deg2rad(10.0) ** 2, 1.0, 1.0, 1e-3])
    pairs = []
    for i, o in enumerate(walls):
        c = loc._wall_candidate(rough.walls[i], np.array([o.alpha, o.beta]), o.cov, CAM)
        pairs.append(Pairing(i, c.feature_id, c.building, c.z, c.make, "wall"))
    one = iterated_update(x0, P0, {0: 3}, pairs, max_iter=1)
    it = iterated_update(x0, P0, {0: 3}, pairs)
    assert np.hypot(*(it.x[:2] - true[:2])) < 0.3 < np.hypot(*(one.x[:2] - true[:2]))


def _predicted_cov(model, v, w, dt, n_steps):
    from visnav.estimation.ekf import EKF

    ekf = EKF(np.zeros(3), np.diag([1e-12, 1e-12, 1e-12]))
    for _ in range(n_steps):
        ekf.predict(model, [v, w], dt)
    return ekf.robot_cov


def test_slip_odometry_q_matches_the_encoder_error_model_and_not_the_step_size(rng):
    """Q from the encoder model's random slip: the predicted covariance after 10 m does not depend on dt,
    and equals the spread of 4000 simulated slip draws (EncoderErrorModel.true_increments)."""
    from visnav.geometry import arc_step
    from visnav.pipelines.localize import odometry_model
    from visnav.sim.campus import campus_encoder_errors
    from visnav.sim.robot import DiffDriveParams, body_to_wheel

    model, errors, robot = odometry_model(), campus_encoder_errors(), DiffDriveParams()
    v, w, dt, n = 1.0, 0.05, 0.1, 100  # 10 m on a gentle arc
    P = _predicted_cov(model, v, w, dt, n)
    P_fine = _predicted_cov(model, v, w, dt / 4, 4 * n)
    np.testing.assert_allclose(P, P_fine, rtol=0.02)
    assert P[2, 2] == pytest.approx(errors.yaw_noise_std_rad_per_sqrt_m**2 * 10.0, rel=0.01)
    wl, wr = body_to_wheel(v, w, robot)
    runs = 4000
    pose = np.zeros((runs, 3))
    for _ in range(n):
        ds, dth = errors.true_increments(wl * dt, wr * dt, robot, rng.standard_normal((runs, 2)))
        pose = arc_step(pose, ds, dth)
    mean = model.predict(np.zeros(3), np.array([v * n * dt, w * n * dt]), 1.0)  # the noise-free arc
    e = pose - mean
    emp = e.T @ e / runs
    np.testing.assert_allclose(np.diag(emp), np.diag(P), rtol=0.12)
    assert emp[1, 2] == pytest.approx(P[1, 2], rel=0.12)


def test_route_benchmark_honours_no_vanishing_points():
    """`benchmarks/localize_montecarlo.py --route-no-vp` reaches the filter (it used to be ignored)."""
    import importlib.util
    from pathlib import Path

    path = Path(__file__).resolve().parents[1] / "benchmarks" / "localize_montecarlo.py"
    spec = importlib.util.spec_from_file_location("localize_montecarlo", path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    task = {"seed": 0, "k": 0, "association": "jcbb", "max_frames": 2}
    with_vp = mod.route_task({**task, "route_vps": True})
    without = mod.route_task({**task, "route_vps": False})
    assert with_vp[3]["vanishing_point"].size > 0
    assert without[3]["vanishing_point"].size == 0 and without[3]["wall"].size > 0


def test_corners_wait_for_a_tight_prior():
    """With ``corner_max_position_std_m`` the corners of a frame are left out (and counted) while the
    position std is above it, and fused once it is below."""
    from visnav.vision.skyline import CornerObservation

    rough = load_example_map()
    true = np.array([-2.0, -14.0, np.deg2rad(140.0)])
    corner = CornerObservation(u_px=320.0, d_px=10.0, cov=np.diag([1.0, 0.1]), v_top=100.0, side=1)
    wide = RoughMapLocalizer(rough, CAM, corner_max_position_std_m=1.0)
    wide.start(true, np.diag([4.0, 1.0, 0.01]))
    assert wide.position_std_m() == pytest.approx(2.0)
    _, _, up = wide.update_frame([], [], [corner])
    assert wide.dropped["corner"] == 1 and up.n_observed == 0
    tight = RoughMapLocalizer(rough, CAM, corner_max_position_std_m=1.0)
    tight.start(true, np.diag([0.25, 0.25, 0.01]))
    _, _, up = tight.update_frame([], [], [corner])
    assert up.n_observed == 1  # offered to the association (matched or dropped there)


def test_corners_are_kept_only_where_a_wall_of_their_building_ends():
    from visnav.localization.frontend import corners_at_wall_ends
    from visnav.vision.skyline import CornerObservation
    from visnav.vision.walls import WallObservation

    cov = np.eye(2)
    wall = WallObservation(alpha=10.0, beta=0.0, cov=cov, u_min=-40.0, u_max=20.0, n_inliers=30)
    cx = 160.0

    def corner(u_raw: float, side: int) -> CornerObservation:
        return CornerObservation(u_raw, 10.0, cov, 30.0, side)

    at_right_end = corner(cx + 24.0, -1)  # building on its left, the wall ends 4 px before it
    at_left_end = corner(cx - 45.0, +1)  # building on its right, the wall starts 5 px after it
    wrong_side = corner(cx + 20.0, +1)  # the wall's right end, but the building on the right
    mid_wall = corner(cx - 10.0, -1)  # a cloud border above the middle of the wall
    kept = corners_at_wall_ends([at_right_end, at_left_end, wrong_side, mid_wall], [wall], cx, 7.0)
    assert kept == [at_right_end, at_left_end]
    assert corners_at_wall_ends([at_right_end], [wall], cx, 3.0) == []
    assert corners_at_wall_ends([at_right_end], [], cx, 7.0) == []
    from visnav.errors import ConfigError
    from visnav.localization.frontend import StereoFrontEnd

    with pytest.raises(ConfigError, match="corner_wall_px"):
        StereoFrontEnd(CAM, corner_wall_px=0.0)


def test_city_and_paper_front_ends_apply_the_corner_rule_as_documented():
    """The city front end keeps corners at wall ends within one SAD window and drops floating walls (the
    foot rows scaled with the width); the paper's keeps all."""
    from visnav.localization.frontend import StereoFrontEnd
    from visnav.pipelines.city import city_frontend, make_rig

    for rig_name, window, rows in (("paper-small", 7.0, 4), ("paper", 11.0, 8), ("kitti", 11.0, 16)):
        front = city_frontend(make_rig(rig_name))
        assert front.corner_wall_px == window == front.stereo.block_size
        assert front.walls.max_bottom_height_m == 1.5 and front.walls.hidden_foot_rows == rows
    assert StereoFrontEnd(CAM).corner_wall_px is None
    assert StereoFrontEnd(CAM).walls.max_bottom_height_m is None


def test_vanishing_point_without_a_wall_below_pairs_with_the_map_wall_predicted_there():
    """A skyline over columns where no wall observation was paired is named by the map wall that the
    pose predicts under it, if that wall's building was paired in the frame: the heading is pulled
    to the truth; with no wall paired in the frame it stays unpaired (as over empty columns)."""
    from visnav.vision.skyline import SkylineSegment, VanishingPointObservation
    from visnav.vision.walls import WallObservation

    rough = load_example_map()
    true = np.array([-2.0, -14.0, np.deg2rad(140.0)])
    loc = RoughMapLocalizer(rough, CAM)
    loc.start(true + np.array([0.0, 0.0, np.deg2rad(4.0)]), np.diag([1.0, 1.0, np.deg2rad(8.0) ** 2]))
    predicted = loc._predicted_columns(loc.pose)
    w, (u_lo, u_hi) = max(predicted, key=lambda item: item[1][1] - item[1][0])
    z = loc._wall_candidate(w, np.zeros(2), np.eye(2), CAM).make(true).predict(true, None)
    left = u_lo + 0.3 * (u_hi - u_lo)  # the wall observed on the left part of its span only
    wall = WallObservation(
        alpha=z[0], beta=z[1], cov=np.diag([0.05, 1e-6]), u_min=u_lo, u_max=left, n_inliers=50
    )
    right = int(left + 0.5 * (u_hi - left) + CAM.cx_px)
    seg = SkylineSegment(right - 3, right + 3, 50.0, 0.0, np.eye(2), 0.5)
    theta_vp = (np.pi / 2 + w.theta_b_rad - true[2]) % np.pi  # the VP that wall shows at the truth
    vp = VanishingPointObservation(theta_vp, np.deg2rad(0.5), np.inf, seg)
    assert loc.associate([], [vp]).vanishing_points[0] is None  # no building paired in the frame
    a = loc.associate([wall], [vp])
    assert a.walls[0] is not None and a.walls[0].feature_id == w.wall_id
    p = a.vanishing_points[0]
    assert p is not None and p.building == w.building
    assert abs((rough.walls[p.feature_id].theta_b_rad - w.theta_b_rad + np.pi / 2) % np.pi - np.pi / 2) < 0.02
    loc.apply("wall", a.walls, start=a.solution)
    assert loc.apply("vanishing_point", a.vanishing_points).n_matched == 1
    assert abs(np.rad2deg(loc.pose[2] - true[2])) < 0.5


def test_vanishing_point_pairs_only_with_a_wall_at_its_facade_disparity():
    """A roof line whose facade (the disparity just below it) is not at the wall's range belongs to
    another building seen above that wall: it is not paired with the wall, neither with the one
    observed under it nor with the one predicted there (a roof twice as far); at the wall's disparity
    it is."""
    from dataclasses import replace

    from visnav.vision.skyline import SkylineSegment, VanishingPointObservation
    from visnav.vision.walls import WallObservation

    rough = load_example_map()
    true = np.array([-2.0, -14.0, np.deg2rad(140.0)])
    loc = RoughMapLocalizer(rough, CAM)
    loc.start(true + np.array([0.0, 0.0, np.deg2rad(4.0)]), np.diag([1.0, 1.0, np.deg2rad(8.0) ** 2]))
    w, (u_lo, u_hi) = max(loc._predicted_columns(loc.pose), key=lambda item: item[1][1] - item[1][0])
    z = loc._wall_candidate(w, np.zeros(2), np.eye(2), CAM).make(true).predict(true, None)
    theta_vp = (np.pi / 2 + w.theta_b_rad - true[2]) % np.pi
    for observed_to in (u_hi, u_lo + 0.3 * (u_hi - u_lo)):  # under the observed wall / predicted only
        wall = WallObservation(
            alpha=z[0], beta=z[1], cov=np.diag([0.05, 1e-6]), u_min=u_lo, u_max=observed_to, n_inliers=50
        )
        col = observed_to + 0.5 * (u_hi - observed_to) if observed_to < u_hi else 0.5 * (u_lo + u_hi)
        right = int(col + CAM.cx_px)
        d_wall = float(z[0] + z[1] * (right - CAM.cx_px))
        vp = VanishingPointObservation(
            theta_vp, np.deg2rad(0.5), np.inf, SkylineSegment(right - 3, right + 3, 50.0, 0.0, np.eye(2), 0.5)
        )
        for d, paired in ((None, True), (d_wall + 0.2, True), (0.5 * d_wall, False), (np.nan, False)):
            a = loc.associate([wall], [replace(vp, disparity_px=d)])
            assert a.walls[0] is not None and a.walls[0].feature_id == w.wall_id
            assert (a.vanishing_points[0] is not None) == paired, (observed_to, d)
    loose = RoughMapLocalizer(rough, CAM, vp_facade_tol_px=None)  # the rule off: columns only
    loose.start(loc.history[0].mean, loc.history[0].cov)
    assert loose.associate([wall], [replace(vp, disparity_px=np.nan)]).vanishing_points[0] is not None
