"""Bearing-only SLAM: model Jacobians, landmark initialisation, consistency, bad input."""

from __future__ import annotations

import numpy as np
import pytest

from visnav.errors import ConfigError
from visnav.estimation import EKF, BearingModel, integrate_odometry, nees
from visnav.geometry import arc_step, wrap_angle
from visnav.sensors import OdometryLog
from visnav.slam import (
    BearingOnlySlam,
    CalibratedOdometryModel,
    InverseDepthBearingModel,
    ParticleInitializer,
    RateOdometryModel,
    inverse_depth_to_point,
    landmark_point,
    make_initializer,
)
from visnav.slam.initialization import convert_to_point


def _num_jac(f, x, eps=1e-6):
    x = np.asarray(x, dtype=float)
    cols = []
    for i in range(x.size):
        d = np.zeros_like(x)
        d[i] = eps
        cols.append((np.atleast_1d(f(x + d)) - np.atleast_1d(f(x - d))) / (2 * eps))
    return np.column_stack(cols)


@pytest.mark.parametrize("seed", range(6))
def test_inverse_depth_jacobians_match_finite_differences(seed):
    rng = np.random.default_rng(seed)
    robot = np.array([*rng.uniform(-2, 2, 2), rng.uniform(-np.pi, np.pi)])
    lm = np.array([*rng.uniform(-2, 2, 2), rng.uniform(-np.pi, np.pi), rng.uniform(0.1, 1.5)])
    model = InverseDepthBearingModel(sigma_rad=0.01)
    H_r, H_l = model.jacobians(robot, lm)
    z0 = model.predict(robot, lm)

    def h_r(r):
        return wrap_angle(model.predict(r, lm) - z0)

    def h_l(m):
        return wrap_angle(model.predict(robot, m) - z0)

    assert np.allclose(H_r, _num_jac(h_r, robot), atol=1e-6)
    assert np.allclose(H_l, _num_jac(h_l, lm), atol=1e-6)


def test_inverse_depth_agrees_with_point_bearing():
    rng = np.random.default_rng(1)
    robot = np.array([0.3, -0.2, 0.4])
    lm = np.array([1.0, 2.0, 0.7, 0.3])
    point, J = inverse_depth_to_point(lm)
    assert np.allclose(
        InverseDepthBearingModel(sigma_rad=0.01).predict(robot, lm),
        BearingModel(sigma_rad=0.01).predict(robot, point),
    )
    assert np.allclose(J, _num_jac(lambda m: inverse_depth_to_point(m)[0], lm), atol=1e-6)
    del rng


@pytest.mark.parametrize("u", [(0.3, 0.0), (0.3, 0.5), (0.0, 0.8), (-0.2, -0.3)])
def test_rate_odometry_model_is_rate_independent(u):
    """Pose variance added over one second is the same at 10 Hz and 100 Hz (noise ~ distance, turn, time)."""
    model = RateOdometryModel()
    totals = []
    for dt in (0.1, 0.01):
        P = np.zeros((3, 3))
        x = np.zeros(3)
        for _ in range(int(round(1.0 / dt))):
            F_x, F_u = model.jacobians(x, np.array(u), dt)
            P = F_x @ P @ F_x.T + F_u @ model.control_cov(np.array(u), dt) @ F_u.T
            x = model.predict(x, np.array(u), dt)
        totals.append(P)
    assert np.allclose(totals[0], totals[1], rtol=0.05, atol=1e-6)
    assert np.allclose(
        model.predict(np.zeros(3), np.array(u), 0.5), arc_step(np.zeros(3), u[0] * 0.5, u[1] * 0.5)
    )


def test_particle_initialisation_converges_on_a_synthetic_ray(rng):
    """The paper's PF (1000 samples up to 7 m) registers a landmark near its true position."""
    true_lm = np.array([4.0, 2.0])
    init = ParticleInitializer(register_std_m=0.1)
    ekf = EKF([0.0, 0.0, 0.0], np.diag([1e-8, 1e-8, 1e-8]))
    outcome = "pending"
    for k in range(60):
        pose = np.array([0.0, 0.05 * k, 0.0])
        ekf = EKF(pose, np.diag([1e-8] * 3)) if outcome == "pending" else ekf
        z = np.arctan2(true_lm[1] - pose[1], true_lm[0] - pose[0]) + 0.003 * rng.standard_normal()
        if k == 0:
            init.observe(ekf, 7, float(z), 0.003, rng)
            samples = init.pending_samples(7)
            r = np.hypot(*samples.T)
            assert len(samples) == 1000 and r.max() <= 7.0 + 1e-9  # the ray up to 7 m
            continue
        outcome = init.observe(ekf, 7, float(z), 0.003, rng)
        if outcome == "registered":
            break
    assert outcome == "registered"
    mean, cov = landmark_point(ekf, 7)
    assert np.linalg.norm(mean - true_lm) < 0.3
    assert np.sqrt(np.linalg.eigvalsh(cov)[-1]) < 0.1
    assert np.allclose(ekf.P[3:5, :3], 0.0)  # Eq. 19: no cross-covariance in the paper mode


def test_consistent_registration_has_cross_covariance(rng):
    init = make_initializer("consistent", register_std_m=0.2)
    P0 = np.diag([1e-4, 1e-4, 1e-5])
    ekf = EKF([0.0, 0.0, np.pi / 2], P0)
    true_lm = np.array([3.0, 1.0])
    for _ in range(80):
        pose = ekf.robot_mean
        z = np.arctan2(true_lm[1] - pose[1], true_lm[0] - pose[0]) - pose[2]
        if init.observe(ekf, 1, float(z), 0.003, rng) == "registered":
            break
        ekf.predict(RateOdometryModel(), (0.2, 0.0), 0.1)
    assert ekf.has_landmark(1)
    cross = ekf.P[3:5, :3]
    assert np.abs(cross).max() > 1e-4
    assert np.all(np.linalg.eigvalsh(ekf.P) > -1e-12)


def test_inverse_depth_conversion_keeps_the_gaussian():
    rng = np.random.default_rng(3)
    ekf = EKF([0.1, 0.2, 0.3], np.diag([0.01, 0.02, 0.003]))
    ekf.add_landmark(5, [0.5, 0.5], np.eye(2) * 0.1, cross_cov=rng.normal(size=(2, 3)) * 0.01)
    make_initializer("inverse-depth").observe(ekf, 9, 0.2, 0.01, rng)
    mean_before, cov_before = landmark_point(ekf, 9)
    P_before = ekf.P.copy()
    convert_to_point(ekf, 9)
    mean_after, cov_after = landmark_point(ekf, 9)
    assert np.allclose(mean_before, mean_after) and np.allclose(cov_before, cov_after)
    assert np.allclose(ekf.P[:5, :5], P_before[:5, :5])  # robot and the other landmark untouched
    assert ekf.landmark_mean(9).shape == (2,)


def _circle_run(rng, n_steps=600, dt=0.1, sigma=0.01):
    """Robot on a circle of radius 2 m around 8 landmarks outside it; odometry with noise as modelled."""
    model = RateOdometryModel(k_ds=0.03, k_dth=0.03, k_dth_ds=0.02, k_dt_v=0.005, k_dt_w=0.005)
    lms = {
        i: 4.0 * np.array([np.cos(a), np.sin(a)])
        for i, a in enumerate(np.linspace(0, 2 * np.pi, 8, endpoint=False))
    }
    u_true = np.array([0.3, 0.15])
    x = np.array([2.0, 0.0, np.pi / 2])
    poses, t_obs, ids, bearings, v_meas, w_meas = [x], [], [], [], [], []
    for k in range(n_steps):
        Q = model.control_cov(u_true, dt)
        u_meas = u_true + rng.multivariate_normal(np.zeros(2), Q)
        v_meas.append(u_meas[0])
        w_meas.append(u_meas[1])
        x = model.predict(x, u_true, dt)
        poses.append(x)
        if k % 2 == 0:
            for lid, p in lms.items():
                b = wrap_angle(np.arctan2(p[1] - x[1], p[0] - x[0]) - x[2])
                if abs(b) < 0.6:
                    t_obs.append((k + 1) * dt)
                    ids.append(lid)
                    bearings.append(b + sigma * rng.standard_normal())
    t = np.arange(n_steps + 1) * dt
    # the measured control of interval k (t_k..t_k+1) is u_meas[k]; the last sample holds nothing
    odo = OdometryLog(t, np.append(v_meas, 0.0), np.append(w_meas, 0.0))
    return model, np.array(poses), odo, np.array(t_obs), np.array(ids), np.array(bearings), lms


def test_inverse_depth_slam_is_consistent_on_a_synthetic_run():
    """Odometry noise drawn from the filter's own model: the robot NEES (3 dof), averaged over each run and
    then over 4 runs, is about 3 (measured 2.77: 2.56, 2.02, 4.05, 2.46), the path far better than dead
    reckoning and the map right. The band is wide for the correlation of a run's steps, and still fails
    on a dropped landmark-robot cross-covariance, a sign error in the bearing Jacobian or no update."""
    means, ratios, lm_medians = [], [], []
    for seed in range(4):
        rng = np.random.default_rng(seed)
        model, poses, odo, t_obs, ids, b, lms = _circle_run(rng)
        slam = BearingOnlySlam(bearing_sigma_rad=0.01, init_mode="inverse-depth", motion=model)
        res = slam.run(odo, t_obs, ids, b, start_pose=poses[0], start_cov=np.diag([1e-6] * 3), rng=rng)
        err = res.trajectory.poses - poses
        err[:, 2] = wrap_angle(err[:, 2])
        means.append(float(np.mean(nees(err, res.pose_covs))))
        dead = integrate_odometry(odo, poses[0]).poses
        ratios.append(np.sqrt(np.mean(np.sum(err[:, :2] ** 2, axis=1)))
                      / np.sqrt(np.mean(np.sum((dead[:, :2] - poses[:, :2]) ** 2, axis=1))))
        lm_ids, lm_means, _ = res.landmark_arrays()
        lm_err = np.linalg.norm(lm_means - np.array([lms[i] for i in lm_ids]), axis=1)
        assert len(lm_ids) >= 6
        lm_medians.append(float(np.median(lm_err)))
        assert np.all(np.isfinite(res.trajectory.poses))
    print("NEES per run", means, "ATE / dead reckoning", ratios, "median landmark error", lm_medians)
    assert np.mean(ratios) < 0.5, ratios  # measured 0.39
    assert 1.5 < np.mean(means) < 4.5, means
    assert max(lm_medians) < 0.6, lm_medians


def test_nan_and_outlier_bearings_are_counted_rejections(rng):
    lm = np.array([2.0, 0.6])
    slam = BearingOnlySlam(bearing_sigma_rad=0.01, init_mode="inverse-depth").reset(
        [0, 0, 0], np.eye(3) * 1e-6
    )
    x = np.zeros(3)
    for _ in range(6):
        assert slam.observe(1, float(np.arctan2(lm[1] - x[1], lm[0] - x[0]) - x[2]), rng) != "rejected"
        slam.predict(0.0, 0.3, 0.5)  # turning on the spot...
        slam.predict(0.2, 0.0, 0.5)  # ...and moving: parallax
        x = arc_step(arc_step(x, 0.0, 0.15), 0.1, 0.0)
    x_before = slam.ekf_.x.copy()
    assert slam.observe(1, float("nan"), rng) == "rejected"
    assert (
        slam.observe(1, float(wrap_angle(np.arctan2(lm[1] - x[1], lm[0] - x[0]) - x[2] + 1.5)), rng)
        == "rejected"
    )
    assert np.array_equal(slam.ekf_.x, x_before)
    assert slam.stats_.n_rejected_invalid == 1 and slam.stats_.n_rejected_gate == 1
    assert slam.stats_.rejected_observations == 2
    assert np.all(np.isfinite(slam.ekf_.P))


def _two_landmark_slam(rng):
    """An inverse-depth EKF that has mapped landmarks 1 and 2 with parallax; returns (slam, pose, lms)."""
    lms = {1: np.array([2.0, 0.6]), 2: np.array([2.5, -0.8])}
    slam = BearingOnlySlam(bearing_sigma_rad=0.01, init_mode="inverse-depth").reset(
        [0, 0, 0], np.eye(3) * 1e-6
    )
    x = np.zeros(3)
    for _ in range(6):
        for lid, lm in lms.items():
            slam.observe(lid, float(np.arctan2(lm[1] - x[1], lm[0] - x[0]) - x[2]), rng)
        slam.predict(0.0, 0.3, 0.5)
        slam.predict(0.2, 0.0, 0.5)
        x = arc_step(arc_step(x, 0.0, 0.15), 0.1, 0.0)
    return slam, x, lms


def _bearing(x, lm, offset=0.0):
    return float(wrap_angle(np.arctan2(lm[1] - x[1], lm[0] - x[0]) - x[2] + offset))


def test_a_landmark_gated_out_repeatedly_is_started_afresh(rng):
    """A landmark made confident at a wrong place is removed after ``reseed_after`` gated bearings in a
    row while the robot agrees with another landmark, then re-initialised from the next bearing."""
    slam, x, lms = _two_landmark_slam(rng)
    reseed_after = slam.initializer_.reseed_after
    assert reseed_after == 5
    for _ in range(reseed_after - 1):
        assert slam.observe(1, _bearing(x, lms[1], 1.5), rng) == "rejected"
        assert slam.observe(2, _bearing(x, lms[2]), rng) == "updated"  # the robot agrees with landmark 2
    assert slam.ekf_.has_landmark(1) and slam.stats_.n_reseeded == 0
    assert slam.observe(1, _bearing(x, lms[1], 1.5), rng) == "rejected"
    assert not slam.ekf_.has_landmark(1) and slam.stats_.n_reseeded == 1
    assert slam.observe(1, _bearing(x, lms[1], 1.5), rng) == "registered"  # started afresh on the new ray
    assert slam.ekf_.has_landmark(1) and 1 in slam.n_updates_
    assert np.all(np.isfinite(slam.ekf_.P))


def test_a_landmark_is_not_reseeded_while_nothing_agrees_with_the_robot(rng):
    """Every landmark in view gated (the robot's heading slipped beyond its noise model): re-seeding would
    re-anchor good landmarks at the wrong heading, so they are kept; once the robot's covariance has
    grown enough, their bearings are accepted again and correct it."""
    slam, x, lms = _two_landmark_slam(rng)
    slip = 0.5  # the true heading is 0.5 rad behind the filter's: every bearing reads 0.5 rad more
    for _ in range(3 * slam.initializer_.reseed_after):
        for lid in (1, 2):
            assert slam.observe(lid, _bearing(x, lms[lid], slip), rng) == "rejected"
    assert slam.ekf_.has_landmark(1) and slam.ekf_.has_landmark(2) and slam.stats_.n_reseeded == 0
    for _ in range(20):  # the robot turns on the spot a little, its heading variance grows
        slam.predict(0.0, 0.3, 0.5)
        slam.predict(0.0, -0.3, 0.5)
    outcomes = [slam.observe(lid, _bearing(x, lms[lid], slip), rng) for lid in (1, 2) for _ in range(5)]
    assert "updated" in outcomes
    assert abs(float(wrap_angle(slam.ekf_.robot_mean[2] - (x[2] - slip)))) < 0.1


def test_particle_mode_rejects_bearings_inconsistent_with_the_cloud(rng):
    slam = BearingOnlySlam(bearing_sigma_rad=0.01, init_mode="paper").reset([0, 0, 0], np.eye(3) * 1e-6)
    assert slam.observe(4, 0.2, rng) == "pending"
    assert slam.observe(4, -2.0, rng) == "rejected"
    assert slam.stats_.n_rejected_init == 1


def test_config_errors_name_the_parameter():
    with pytest.raises(ConfigError, match="init mode"):
        make_initializer("magic")
    with pytest.raises(ConfigError, match="n_particles"):
        ParticleInitializer(n_particles=3)
    with pytest.raises(ConfigError, match="bearing_sigma_rad"):
        BearingOnlySlam(bearing_sigma_rad=-1.0)
    with pytest.raises(ConfigError, match="gate_probability"):
        BearingOnlySlam(gate_probability=1.5)


def test_same_seed_same_result():
    out = []
    for _ in range(2):
        rng = np.random.default_rng(11)
        model, poses, odo, t_obs, ids, b, _ = _circle_run(rng, n_steps=200)
        slam = BearingOnlySlam(init_mode="paper", motion=model)
        out.append(
            slam.run(
                odo,
                t_obs,
                ids,
                b,
                start_pose=poses[0],
                start_cov=np.eye(3) * 1e-6,
                rng=np.random.default_rng(5),
            ).trajectory.poses
        )
    assert np.array_equal(out[0], out[1])


@pytest.mark.parametrize("speed_scale", [False, True])
@pytest.mark.parametrize("u", [(0.4, 0.3), (0.3, 0.0), (-0.2, 1e-9), (0.0, -0.8)])
def test_calibrated_odometry_jacobians_match_finite_differences(u, speed_scale):
    model = CalibratedOdometryModel(speed_scale=speed_scale)
    r = model.state_dim
    robot = np.array([0.5, -1.0, 2.5] + ([1.04, 0.93] if speed_scale else [0.93]))
    u = np.asarray(u, dtype=float)
    dt = 0.3
    F_x, F_u = model.jacobians(robot, u, dt)
    Q = model.control_cov(u, dt)
    assert F_x.shape == (r, r) and F_u.shape == (r, r - 1) and Q.shape == (r - 1, r - 1)

    def f_x(x):
        out = model.predict(x, u, dt)
        out[2] = x[2] + wrap_angle(out[2] - x[2])
        return out

    def f_noise(w):  # noise input: command noise, then the calibration random walks (after the step)
        out = model.predict(robot, u + w[:2], dt)
        out[2] = robot[2] + wrap_angle(out[2] - robot[2])
        out[3:] += w[2:]
        return out

    np.testing.assert_allclose(F_x, _num_jac(f_x, robot), atol=1e-7)
    np.testing.assert_allclose(F_u, _num_jac(f_noise, np.zeros(r - 1)), atol=1e-7)
    np.testing.assert_allclose(model.predict(robot, u, dt)[3:], robot[3:])
    walks = [model.walk_k_v, model.walk_k_w] if speed_scale else [model.walk_k_w]
    np.testing.assert_allclose(Q[2:, 2:], np.diag(np.square(walks) * dt))
    np.testing.assert_allclose(Q[:2, :2], model.odometry.control_cov(u, dt))
    assert np.all(np.linalg.eigvalsh(Q) > 0)


def test_turn_rate_calibration_learns_an_over_turning_odometry():
    """Odometry that reports 1/0.93 of the true turn rate: k_w converges to ~0.93 and the path improves."""
    errs = {}
    for seed in range(2):
        rng = np.random.default_rng(seed)
        model, poses, odo, t_obs, ids, b, _ = _circle_run(rng)
        over = OdometryLog(odo.t_s, odo.v_mps, odo.omega_radps / 0.93)
        for name, motion in [("plain", model), ("calibrated", CalibratedOdometryModel(odometry=model))]:
            slam = BearingOnlySlam(bearing_sigma_rad=0.01, init_mode="inverse-depth", motion=motion)
            res = slam.run(over, t_obs, ids, b, start_pose=poses[0], start_cov=np.eye(3) * 1e-6, rng=rng)
            err = np.linalg.norm(res.trajectory.poses[:, :2] - poses[:, :2], axis=1)
            errs.setdefault(name, []).append(float(np.sqrt(np.mean(err**2))))
            if name == "calibrated":
                assert res.robot_extra.shape == (len(over), 1)
                assert abs(res.robot_extra[-1, 0] - 0.93) < 0.02, res.robot_extra[-1]
                assert res.pose_covs.shape == (len(over), 3, 3)
    print(errs)
    assert np.mean(errs["calibrated"]) < 0.95 * np.mean(errs["plain"]), errs


def _straight_run(rng, sigma=0.003):
    """A robot driving 4 m along +x at 0.4 m/s: landmark 0 dead ahead (head-on, no parallax), landmark 1
    3 m to the side (its bearing sweeps ~70 degrees)."""
    dt, n = 0.1, 100
    lms = {0: np.array([8.0, 0.0]), 1: np.array([2.0, 3.0])}
    t = np.arange(n + 1) * dt
    odo = OdometryLog(t, np.full(n + 1, 0.4), np.zeros(n + 1))
    t_obs, ids, bearings = [], [], []
    for k in range(1, n + 1):
        x = np.array([0.4 * k * dt, 0.0, 0.0])
        for lid, p in lms.items():
            t_obs.append(t[k] - 1e-9)
            ids.append(lid)
            bearings.append(float(wrap_angle(np.arctan2(p[1] - x[1], p[0] - x[0]))) + sigma * rng.normal())
    return odo, np.array(t_obs), np.array(ids), np.array(bearings), lms


def test_inverse_depth_registers_only_landmarks_whose_position_is_observed(rng):
    """Both landmarks enter the filter on their first bearing; only the one seen with parallax is
    registered (point std under register_std_m); the head-on one stays a candidate, its std metres."""
    odo, t_obs, ids, b, lms = _straight_run(rng)
    motion = RateOdometryModel(k_ds=0.01, k_dth=0.01, k_dth_ds=0.005, k_dt_v=0.001, k_dt_w=0.001)
    slam = BearingOnlySlam(bearing_sigma_rad=0.003, init_mode="inverse-depth", motion=motion)
    res = slam.run(odo, t_obs, ids, b, start_pose=np.zeros(3), start_cov=np.diag([1e-6] * 3), rng=rng)
    assert set(res.landmarks) == {0, 1}
    side, ahead = res.landmarks[1], res.landmarks[0]
    assert side.registered and not ahead.registered
    assert np.sqrt(np.linalg.eigvalsh(side.cov)[-1]) < 0.15
    assert np.sqrt(np.linalg.eigvalsh(ahead.cov)[-1]) > 0.15
    assert np.linalg.norm(side.mean_xy - lms[1]) < 0.1
    ids_reg, _, _ = res.landmark_arrays(registered_only=True)
    assert ids_reg.tolist() == [1]
    # without the test, every landmark of the filter is registered (the former behaviour)
    slam_all = BearingOnlySlam(
        bearing_sigma_rad=0.003,
        init_mode=make_initializer("inverse-depth", register_std_m=None),
        motion=motion,
    )
    res_all = slam_all.run(odo, t_obs, ids, b, start_pose=np.zeros(3), start_cov=np.diag([1e-6] * 3), rng=rng)
    assert all(lm.registered for lm in res_all.landmarks.values())
    with pytest.raises(ConfigError, match="register_std_m"):
        make_initializer("inverse-depth", register_std_m=-1.0)
