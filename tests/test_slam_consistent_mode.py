"""The ``consistent`` landmark-initialisation mode: pose clones, buffered bearings re-used, exact
cross-covariance (:mod:`visnav.slam.cloning`, :class:`visnav.slam.initialization.ParticleInitializer`)."""

from __future__ import annotations

import numpy as np
import pytest

from visnav.errors import ConfigError
from visnav.estimation import EKF, nees
from visnav.geometry import wrap_angle
from visnav.slam import RateOdometryModel, landmark_point, make_initializer
from visnav.slam.cloning import append_clone, clone_poses, replace_block
from visnav.slam.initialization import clone_group_id
from visnav.slam.models import InverseDepthBearingModel


def _ekf_with_a_landmark() -> EKF:
    rng = np.random.default_rng(1)
    A = rng.standard_normal((6, 6))
    P = A @ A.T + 0.1 * np.eye(6)
    ekf = EKF([0.5, -0.2, 0.3], P[:3, :3])
    ekf.add_landmark(4, [2.0, 1.0], P[3:5, 3:5], cross_cov=P[3:5, :3])
    return ekf


def test_a_clone_copies_the_robot_rows_exactly():
    ekf = _ekf_with_a_landmark()
    before = ekf.P.copy()
    append_clone(ekf, -1)
    P = ekf.P
    assert ekf.n == 8
    assert np.allclose(ekf.x[5:8], ekf.x[:3])
    assert np.allclose(P[5:8, 5:8], before[:3, :3])
    assert np.allclose(P[5:8, :5], before[:3, :5])  # cross-covariance = the robot rows
    assert np.allclose(P[:5, :5], before)
    # prediction moves the robot, not the clone, and keeps the clone's correlation right
    ekf.predict(RateOdometryModel(), (0.3, 0.1), 0.5)
    append_clone(ekf, -1)
    P = ekf.P
    assert np.allclose(clone_poses(ekf, -1)[0], [0.5, -0.2, 0.3])
    assert np.allclose(P[8:11, :3], P[:3, :3])
    assert np.all(np.linalg.eigvalsh(P) > -1e-10)


def test_replace_block_marginalises_exactly():
    ekf = _ekf_with_a_landmark()
    append_clone(ekf, -1)
    append_clone(ekf, -1)
    full = ekf.P.copy()
    start, _ = ekf.landmark_slot(-1)
    rows = np.arange(start + 3, start + 6)
    replace_block(ekf, -1, -1, rows, np.eye(3))  # drop the first clone
    keep = np.r_[0:5, 8:11]
    assert np.allclose(ekf.P, full[np.ix_(keep, keep)])


def _straight_run(init_mode: str, seed: int):
    """A robot drives past a landmark with noisy odometry; bearings at 5 Hz; returns the EKF, the true
    final pose and the true landmark once the initialiser has registered it."""
    rng = np.random.default_rng(seed)
    init = make_initializer(init_mode)
    model = RateOdometryModel(k_ds=0.05, k_dth=0.05, k_dth_ds=0.03, k_dt_v=0.005, k_dt_w=0.005)
    truth = np.array([0.0, 0.0, 0.0])
    ekf = EKF(truth, np.diag([1e-6] * 3))
    lm = np.array([4.0, 1.5])
    sigma = 0.003
    for _ in range(200):
        z = (
            wrap_angle(np.arctan2(lm[1] - truth[1], lm[0] - truth[0]) - truth[2])
            + sigma * rng.standard_normal()
        )
        outcome = init.observe(ekf, 3, float(z), sigma, rng)
        if outcome == "registered":
            return init, ekf, truth, lm
        v, w = 0.2, 0.05
        truth = model.predict(truth, np.array([v, w]), 0.2)
        noise = rng.multivariate_normal(np.zeros(2), model.control_cov(np.array([v, w]), 0.2))
        ekf.predict(model, (v + noise[0], w + noise[1]), 0.2)
    raise AssertionError("never registered")


def test_consistent_registration_reuses_the_buffered_bearings_and_drops_the_clones():
    init, ekf, truth, lm = _straight_run("consistent", 0)
    assert ekf.landmark_ids == [3]  # the clones are gone
    assert not ekf.has_landmark(clone_group_id(3))
    start, k = ekf.landmark_slot(3)
    assert ekf.n == 3 + k
    cross = ekf.P[start : start + k, :3]
    assert np.abs(cross).max() > 1e-6  # registered with cross-covariance to the robot
    mean, cov = landmark_point(ekf, 3)
    err = mean - lm
    assert float(err @ np.linalg.solve(cov, err)) < 13.8  # 2 dof, 99.9 %
    assert np.all(np.linalg.eigvalsh(ekf.P) > -1e-10)
    assert init.pending() == {} and init.auxiliary_ids() == set()


def test_consistent_mode_is_consistent_over_seeds():
    """Robot and landmark NEES right after registration, averaged over runs: about their 3 and 2
    degrees of freedom, where the cloud's own moments (Eq. 18-19, the paper mode) are over-confident."""
    robot = {"consistent": [], "paper": []}
    landmark = {"consistent": [], "paper": []}
    for mode in robot:
        for seed in range(12):
            _, ekf, truth, lm = _straight_run(mode, seed)
            err = ekf.robot_mean - truth
            err[2] = wrap_angle(err[2])
            robot[mode].append(float(nees(err[None], ekf.robot_cov[None])[0]))
            mean, cov = landmark_point(ekf, 3)
            landmark[mode].append(float((mean - lm) @ np.linalg.solve(cov, mean - lm)))
    print({m: (np.mean(robot[m]), np.mean(landmark[m])) for m in robot})
    # measured: robot 5.42, landmark 3.43 (12 runs; 3 and 2 dof); the paper mode's landmark NEES 2463
    assert 3.0 < np.mean(robot["consistent"]) < 6.0
    assert 1.5 < np.mean(landmark["consistent"]) < 5.0
    assert np.mean(landmark["paper"]) > 3 * np.mean(landmark["consistent"])


def test_pending_clones_are_not_reported_as_landmarks():
    from visnav.slam import BearingOnlySlam

    slam = BearingOnlySlam(bearing_sigma_rad=0.003, init_mode="consistent")
    slam.reset([0.0, 0.0, 0.0], np.diag([1e-6] * 3))
    rng = np.random.default_rng(0)
    assert slam.observe(2, 0.3, rng=rng) == "pending"
    assert slam.ekf_.has_landmark(clone_group_id(2))
    assert slam.landmarks() == {}


def test_living_room_lap_is_consistent_and_deterministic():
    """One lap of the living room (geometric bearings): robot NEES about 1.3, not the old 30-100."""
    from visnav.pipelines.slam import slam_on_living_room

    runs = [
        slam_on_living_room(seed=1, laps=1, init_mode="consistent", bearings="geometry")[2] for _ in range(2)
    ]
    a, b = (r.result for r in runs)
    assert np.array_equal(a.trajectory.poses, b.trajectory.poses)
    err = a.trajectory.poses - runs[0].truth.poses
    err[:, 2] = wrap_angle(err[:, 2])
    mean_nees = float(np.mean(nees(err, a.pose_covs + 1e-12 * np.eye(3))))
    assert 0.7 < mean_nees < 3.0, mean_nees  # measured 1.32 (one lap, 3 dof; conservative, as in 50 runs)
    assert runs[0].metrics["n_landmarks"] >= 3
    assert all(lid >= 0 for lid in a.landmarks)
    m = runs[0].metrics  # measured: 0.29 m against 0.91 m for the odometry (0.40 m with no update after
    assert m["ate_rmse_m"] < 0.35, m["ate_rmse_m"]  # registration: the registrations' own updates only)


def test_consistent_mode_options_are_checked():
    with pytest.raises(ConfigError, match="max_clones"):
        make_initializer("consistent", max_clones=1)
    with pytest.raises(ConfigError, match="sigma_rho"):
        make_initializer("consistent", sigma_rho=0.0)


def test_inverse_depth_model_is_what_the_clones_use():
    # the clone update is the inverse-depth bearing of visnav.slam.models, linearised: at the
    # linearisation point it predicts that model's bearing
    from visnav.slam.cloning import CloneBearingModel

    base = InverseDepthBearingModel(sigma_rad=0.01)
    b = np.array([0.0, 0.0, 0.4, 0.3, 0.0, 0.0, 0.0, 1.0, 0.2, 0.1])
    m = CloneBearingModel(base, b, 1)
    assert np.allclose(m.predict(np.zeros(3), b), base.predict(b[7:10], b[:4]))
    H = m.jacobians(np.zeros(3), b)[1]
    H_c, H_l = base.jacobians(b[7:10], b[:4])
    assert np.allclose(H[0, :4], H_l[0]) and np.allclose(H[0, 7:10], H_c[0]) and np.allclose(H[0, 4:7], 0)
