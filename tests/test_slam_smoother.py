"""The bearing-only smoother (visnav.slam.smoother, visnav.slam.factors) and its MRCLAM / CLI wiring."""

from __future__ import annotations

import json
from dataclasses import dataclass

import numpy as np
import pytest

from visnav.errors import ConfigError
from visnav.estimation import BearingModel, UnicycleModel, integrate_odometry, nees
from visnav.eval.metrics import ate
from visnav.geometry import arc_step, relative, wrap_angle
from visnav.sensors import OdometryLog
from visnav.slam.factors import (
    bearing_error,
    between_error,
    control_covariances,
    inverse_depth_bearing_error,
    inverse_depth_points,
    odometry_between_factors,
)
from visnav.slam.models import InverseDepthBearingModel, RateOdometryModel
from visnav.slam.smoother import (
    ArrowSolver,
    BearingOnlySmoother,
    block_tridiagonal_inverse_blocks,
    robust_weights,
)
from visnav.trajectory import Trajectory

START_COV = np.diag([1e-6, 1e-6, 1e-6])
SIGMA = 0.01
MOTION = RateOdometryModel(k_ds=0.05, k_dth=0.05, k_dth_ds=0.05, k_dt_v=0.005, k_dt_w=0.005, k_dth_spot=0.1)


@dataclass
class Problem:
    truth: Trajectory
    odometry: OdometryLog
    t: np.ndarray
    ids: np.ndarray
    z: np.ndarray
    landmarks: dict[int, np.ndarray]


def ring_of_landmarks_seen(t, poses, odo, rng) -> Problem:  # noqa: ANN001
    """Eight landmarks on a 4 m circle about the path's centre, bearings at 5 Hz within 60 deg and 8 m."""
    ang = np.linspace(0, 2 * np.pi, 8, endpoint=False)
    centre = poses[:, :2].mean(axis=0)
    lms = {10 + j: centre + 4.0 * np.array([np.cos(a), np.sin(a)]) for j, a in enumerate(ang)}
    ts, ids, zs = [], [], []
    for i in range(0, t.size, 4):  # 5 Hz camera
        for lid, p in lms.items():
            d = p - poses[i, :2]
            b = wrap_angle(np.arctan2(d[1], d[0]) - poses[i, 2])
            if abs(b) < np.radians(60) and np.hypot(*d) < 8.0:
                ts.append(t[i])
                ids.append(lid)
                zs.append(float(b + SIGMA * rng.standard_normal()))
    return Problem(Trajectory(t, poses), odo, np.array(ts), np.array(ids), np.array(zs), lms)


def make_problem(seed: int, duration_s: float = 60.0) -> Problem:
    """A robot driving a loop among 8 landmarks; odometry with a 4 % turn bias and noise; bearings in a
    +-60 degree field of view up to 8 m at 5 Hz, sigma 0.01 rad. All draws from one seeded Generator."""
    rng = np.random.default_rng(seed)
    dt = 0.05
    t = np.arange(0.0, duration_s, dt)
    v = np.full(t.size, 0.4)
    w = 0.4 * np.sin(2 * np.pi * t / 30.0) + 0.15
    poses = np.zeros((t.size, 3))
    for i in range(1, t.size):
        poses[i] = arc_step(poses[i - 1], v[i - 1] * dt, w[i - 1] * dt)
    odo = OdometryLog(
        t, v * (1 + 0.02 * rng.standard_normal(t.size)), w * 1.04 + 0.02 * rng.standard_normal(t.size)
    )
    return ring_of_landmarks_seen(t, poses, odo, rng)


def consistent_problem(seed: int, duration_s: float = 60.0) -> Problem:
    """The loop of :func:`make_problem` with odometry noise drawn from ``MOTION`` itself and no bias: the
    smoother's model is then the truth, so its errors must match its covariances."""
    rng = np.random.default_rng(seed)
    dt = 0.05
    t = np.arange(0.0, duration_s, dt)
    v, w = np.full(t.size, 0.4), 0.4 * np.sin(2 * np.pi * t / 30.0) + 0.15
    noise = np.array(
        [
            rng.multivariate_normal(np.zeros(2), MOTION.control_cov(np.array([a, b]), dt))
            for a, b in zip(v, w, strict=True)
        ]
    )
    poses = np.zeros((t.size, 3))
    for i in range(1, t.size):
        poses[i] = arc_step(poses[i - 1], v[i - 1] * dt, w[i - 1] * dt)
    odo = OdometryLog(t, v + noise[:, 0], w + noise[:, 1])
    return ring_of_landmarks_seen(t, poses, odo, rng)


def smoother(**kw) -> BearingOnlySmoother:
    kw.setdefault("bearing_sigma_rad", SIGMA)
    return BearingOnlySmoother(motion=MOTION, **kw)


@pytest.fixture(scope="module")
def problem() -> Problem:
    return make_problem(3)


def _solve(sm, problem, ids=None, z=None):
    """``sm`` run on ``problem`` from its true start (``ids`` / ``z``: replaced identities / bearings)."""
    return sm.run(
        problem.odometry,
        problem.t,
        problem.ids if ids is None else ids,
        problem.z if z is None else z,
        start_pose=problem.truth.poses[0],
        start_cov=START_COV,
    )


@pytest.fixture(scope="module")
def solved(problem):
    sm = smoother()
    res = _solve(sm, problem)
    return sm, res


# ------------------------------------------------------------------------------------------ factors
def numeric_jacobian(f, x, eps=1e-6):
    cols = []
    for i in range(x.size):
        d = np.zeros_like(x)
        d[i] = eps
        cols.append((np.atleast_1d(f(x + d)) - np.atleast_1d(f(x - d))) / (2 * eps))
    return np.column_stack(cols)


def test_bearing_factor_matches_the_ekf_model_and_finite_differences(rng):
    poses = np.column_stack([rng.uniform(-3, 3, 20), rng.uniform(-3, 3, 20), rng.uniform(-np.pi, np.pi, 20)])
    points = rng.uniform(-6, 6, (20, 2))
    z = rng.uniform(-1, 1, 20)
    err, j_pose, j_point = bearing_error(poses, points, z)
    model = BearingModel(sigma_rad=SIGMA)
    for i in range(20):
        h = model.predict(poses[i], points[i])[0]
        assert err[i] == pytest.approx(float(wrap_angle(h - z[i])), abs=1e-12)
        H_r, H_l = model.jacobians(poses[i], points[i])
        np.testing.assert_allclose(j_pose[i], H_r[0], atol=1e-12)
        np.testing.assert_allclose(j_point[i], H_l[0], atol=1e-12)

        def f(x, i=i):
            return bearing_error(x[None, :3], x[None, 3:], z[i : i + 1])[0]

        num = numeric_jacobian(f, np.concatenate([poses[i], points[i]]))
        np.testing.assert_allclose(num[0], np.concatenate([j_pose[i], j_point[i]]), atol=1e-6)


def test_inverse_depth_bearing_factor_matches_the_ekf_model_and_finite_differences(rng):
    poses = np.column_stack([rng.uniform(-3, 3, 20), rng.uniform(-3, 3, 20), rng.uniform(-np.pi, np.pi, 20)])
    centres = rng.uniform(-3, 3, (20, 2))
    lms = np.column_stack([rng.uniform(-np.pi, np.pi, 20), rng.uniform(0.05, 1.5, 20)])
    z = rng.uniform(-1, 1, 20)
    err, j_pose, j_lm = inverse_depth_bearing_error(poses, centres, lms, z)
    model = InverseDepthBearingModel(sigma_rad=SIGMA)
    for i in range(20):
        l4 = np.array([*centres[i], *lms[i]])  # the EKF's [x0, y0, phi, rho] with [x0, y0] held fixed
        assert err[i] == pytest.approx(float(wrap_angle(model.predict(poses[i], l4)[0] - z[i])), abs=1e-12)
        H_r, H_l = model.jacobians(poses[i], l4)
        np.testing.assert_allclose(j_pose[i], H_r[0], atol=1e-12)
        np.testing.assert_allclose(j_lm[i], H_l[0, 2:], atol=1e-12)

        def f(x, i=i):
            return inverse_depth_bearing_error(x[None, :3], centres[i : i + 1], x[None, 3:], z[i : i + 1])[0]

        num = numeric_jacobian(f, np.concatenate([poses[i], lms[i]]))
        np.testing.assert_allclose(num[0], np.concatenate([j_pose[i], j_lm[i]]), atol=1e-6)
    points, J = inverse_depth_points(centres, lms)
    for i in range(20):
        num = numeric_jacobian(lambda x, i=i: inverse_depth_points(centres[i : i + 1], x[None])[0][0], lms[i])
        np.testing.assert_allclose(J[i], num, atol=1e-6)
        # the point is on the first ray, at depth 1 / rho
        np.testing.assert_allclose(np.hypot(*(points[i] - centres[i])), 1.0 / lms[i, 1], rtol=1e-12)


def test_between_factor_jacobians_finite_differences(rng):
    a = np.column_stack([rng.uniform(-3, 3, 10), rng.uniform(-3, 3, 10), rng.uniform(-3, 3, 10)])
    b = a + rng.normal(0, 0.5, (10, 3))
    z = relative(a, b) + rng.normal(0, 0.05, (10, 3))
    err, j_a, j_b = between_error(a, b, z)
    expect = relative(a, b) - z
    expect[:, 2] = wrap_angle(expect[:, 2])
    np.testing.assert_allclose(err, expect, atol=1e-12)
    for k in range(10):
        num_a = numeric_jacobian(
            lambda x, k=k: between_error(x[None], b[k : k + 1], z[k : k + 1])[0][0], a[k]
        )
        num_b = numeric_jacobian(
            lambda x, k=k: between_error(a[k : k + 1], x[None], z[k : k + 1])[0][0], b[k]
        )
        np.testing.assert_allclose(j_a[k], num_a, atol=1e-6)
        np.testing.assert_allclose(j_b[k], num_b, atol=1e-6)


def test_control_covariances_match_the_motion_model(rng):
    v, w, dt = rng.uniform(-0.5, 0.5, 7), rng.uniform(-1, 1, 7), rng.uniform(0.01, 0.1, 7)
    batch = control_covariances(MOTION, v, w, dt)
    generic = control_covariances(UnicycleModel(sigma_v_mps=0.02), v, w, dt)
    for i in range(7):
        np.testing.assert_allclose(batch[i], MOTION.control_cov(np.array([v[i], w[i]]), dt[i]), rtol=1e-12)
        np.testing.assert_allclose(
            generic[i], UnicycleModel(sigma_v_mps=0.02).control_cov([v[i], w[i]], dt[i])
        )


def test_between_covariance_equals_the_ekf_prediction(rng):
    """The closed-form segment covariance equals P' = F_x P F_x^T + F_u Q F_u^T run sample by sample."""
    t = np.cumsum(np.r_[0.0, rng.uniform(0.01, 0.03, 120)])
    odo = OdometryLog(t, rng.uniform(0.1, 0.5, t.size), rng.uniform(-1.0, 1.0, t.size))
    nodes = np.array([t[0], t[40] + 0.004, t[-1]])
    btw = odometry_between_factors(odo, nodes, MOTION, floor_sigmas=(1e-9, 1e-9, 1e-9))
    dead = integrate_odometry(odo)
    uni = UnicycleModel()
    for k in range(2):
        cut = np.union1d(t, nodes)
        cut = cut[(cut >= nodes[k]) & (cut <= nodes[k + 1])]
        x = dead.interpolate([nodes[k]]).poses[0]
        P = np.zeros((3, 3))
        for t_a, t_b in zip(cut[:-1], cut[1:], strict=True):
            i = np.searchsorted(t, 0.5 * (t_a + t_b), side="right") - 1
            u, h = np.array([odo.v_mps[i], odo.omega_radps[i]]), t_b - t_a
            F_x, F_u = uni.jacobians(x, u, h)
            P = F_x @ P @ F_x.T + F_u @ MOTION.control_cov(u, h) @ F_u.T
            x = uni.predict(x, u, h)
        th = dead.interpolate([nodes[k]]).poses[0, 2]
        R = np.array([[np.cos(th), np.sin(th), 0], [-np.sin(th), np.cos(th), 0], [0, 0, 1]])
        expect = R @ P @ R.T  # F_u to second order in dt against the exact arc: agree to 1e-4 of the scale
        np.testing.assert_allclose(btw.cov[k], expect, rtol=1e-3, atol=1e-4 * np.abs(expect).max())
        np.testing.assert_allclose(
            btw.sqrt_info[k].T @ btw.sqrt_info[k], np.linalg.inv(btw.cov[k]), rtol=1e-6
        )


def test_block_tridiagonal_inverse_blocks_equal_the_dense_inverse(rng):
    n, d = 6, 3
    A = np.zeros((n * d, n * d))
    for k in range(n):
        M = rng.normal(size=(d, d))
        A[k * d : (k + 1) * d, k * d : (k + 1) * d] = M @ M.T + 3 * np.eye(d)
        if k < n - 1:
            O = 0.3 * rng.normal(size=(d, d))
            A[k * d : (k + 1) * d, (k + 1) * d : (k + 2) * d] = O
            A[(k + 1) * d : (k + 2) * d, k * d : (k + 1) * d] = O.T
    diag = np.array([A[k * d : (k + 1) * d, k * d : (k + 1) * d] for k in range(n)])
    upper = np.array([A[k * d : (k + 1) * d, (k + 1) * d : (k + 2) * d] for k in range(n - 1)])
    blocks = block_tridiagonal_inverse_blocks(diag, upper)
    inv = np.linalg.inv(A)
    for k in range(n):
        np.testing.assert_allclose(blocks[k], inv[k * d : (k + 1) * d, k * d : (k + 1) * d], atol=1e-10)


def _window_information(sm):
    """``J^T J`` of the final window (the whole graph for a batch smoother) and its pose count."""
    g = sm.graph_
    rows = sm._window_rows(g)
    J, _, _ = sm._linearise(g.poses[g.n_first : g.n_active], g.landmarks, g, sm.between_, rows)
    return (J.T @ J).tocsr(), rows.n_pose


def test_arrow_solver_equals_a_dense_solve(solved, rng):
    sm, _ = solved
    H, n = _window_information(sm)
    b = rng.normal(size=H.shape[0])
    x = ArrowSolver(H, 3 * n).solve(b)
    np.testing.assert_allclose(x, np.linalg.solve(H.toarray(), b), rtol=1e-6, atol=1e-9)


def test_gate_marginals_equal_the_dense_inverse(solved):
    """The validation gate's marginals (newest pose, landmark joint) are blocks of ``H^-1``."""
    sm, _ = solved
    H, n = _window_information(sm)
    pose_cov, lm_cov = ArrowSolver(H, 3 * n).newest_and_landmark_marginals()
    inv = np.linalg.inv(H.toarray())
    np.testing.assert_allclose(pose_cov, inv[3 * n - 3 : 3 * n, 3 * n - 3 : 3 * n], rtol=1e-6, atol=1e-12)
    np.testing.assert_allclose(lm_cov, inv[3 * n :, 3 * n :], rtol=1e-6, atol=1e-12)


def test_robust_weights():
    r = np.array([0.0, 0.5, 1.0, 3.0, -10.0])
    w, rho = robust_weights(r, "huber", 1.345)
    np.testing.assert_allclose(w[:3], 1.0)
    assert w[4] == pytest.approx(0.1345)
    assert rho[4] == pytest.approx(1.345 * 10 - 0.5 * 1.345**2)
    w_c, _ = robust_weights(r, "cauchy", 1.0)
    assert w_c[4] == pytest.approx(1 / 101)


# ------------------------------------------------------------------------------------------ estimator
def test_smoother_beats_dead_reckoning_on_a_synthetic_loop(problem, solved):
    sm, res = solved
    truth = problem.truth.interpolate(res.trajectory.t_s)
    dead = integrate_odometry(problem.odometry, problem.truth.poses[0])
    e_est = ate(truth, res.trajectory, align=False).rmse_m
    e_dead = ate(problem.truth.interpolate(dead.t_s), dead, align=False).rmse_m
    assert e_dead > 0.5  # the turn bias makes the dead reckoning drift
    assert e_est < 0.1 * e_dead
    assert e_est < 0.1
    online = ate(truth, sm.online_trajectory_, align=False).rmse_m
    assert online < 0.5 * e_dead
    causal = ate(truth, sm.causal_trajectory_, align=False).rmse_m
    assert online <= causal < e_dead
    assert len(res.landmarks) == 8
    err = np.array([np.hypot(*(lm.mean_xy - problem.landmarks[i])) for i, lm in res.landmarks.items()])
    assert np.sqrt(np.mean(err**2)) < 0.15
    assert res.trajectory.t_s.shape == res.pose_covs.shape[:1]
    assert np.all(np.linalg.eigvalsh(res.pose_covs) > 0)


def test_covariances_are_the_blocks_of_the_inverse_information(problem):
    """Schur complement + block-tridiagonal recursion == the dense inverse of J^T J at the solution (batch);
    landmark covariances carried from inverse depth to the point by the Jacobian of the point."""
    sm = smoother(window_s=None)
    res = _solve(sm, problem)
    g = sm.graph_
    H, n = _window_information(sm)
    cov = np.linalg.inv(H.toarray())
    _, J = inverse_depth_points(g.lm_centre, g.landmarks)
    for j, lid in enumerate(g.landmark_ids):
        s = 3 * n + 2 * j
        expect = J[j] @ cov[s : s + 2, s : s + 2] @ J[j].T
        np.testing.assert_allclose(res.landmarks[lid].cov, expect, rtol=1e-6, atol=1e-12)
    for k in (0, n // 3, n - 1):
        np.testing.assert_allclose(
            sm.node_covs_[k], cov[3 * k : 3 * k + 3, 3 * k : 3 * k + 3], rtol=1e-5, atol=1e-12
        )


@pytest.fixture(scope="module")
def consistent_runs():
    """Four runs of the consistent loop, batch: (problem, result) pairs."""
    out = []
    for seed in range(4):
        p = consistent_problem(seed)
        res = _solve(smoother(window_s=None), p)
        out.append((p, res))
    return out


def test_landmark_and_pose_errors_are_consistent_with_their_covariances(consistent_runs):
    """Odometry noise drawn from the smoother's own model: over 4 runs (32 landmarks, 2 dof) the mean
    landmark NEES is about 2 and the mean robot-pose NEES (3 dof) about 3 (measured: 1.58 and 2.35). The
    bands are wide for the correlation within a run, and still fail on the landmark block without its
    Schur complement or without the inverse-depth Jacobian, on pose marginals missing the landmarks'
    share, and on a bearing sigma used as a variance."""
    lm_nees, pose_nees = [], []
    for p, res in consistent_runs:
        for i, lm in res.landmarks.items():
            e = lm.mean_xy - p.landmarks[i]
            lm_nees.append(float(e @ np.linalg.solve(lm.cov, e)))
        err = res.trajectory.poses - p.truth.interpolate(res.trajectory.t_s).poses
        err[:, 2] = wrap_angle(err[:, 2])
        pose_nees.append(float(np.mean(nees(err, res.pose_covs))))
    assert len(lm_nees) == 32
    assert 0.8 < np.mean(lm_nees) < 3.5, lm_nees
    assert 1.2 < np.mean(pose_nees) < 4.5, pose_nees


def test_fixed_lag_equals_batch_when_it_converges_before_marginalising():
    """A 10-s window (most keyframes marginalised), each window solved to convergence: the back-substituted
    trajectory, the map and the covariances agree with the batch solve; the window stays bounded."""
    problem = consistent_problem(5)
    kw = {"online_iterations": 30, "max_iterations": 50}
    args = (problem.odometry, problem.t, problem.ids, problem.z)
    batch = smoother(window_s=None, **kw)
    rb = batch.run(*args, start_pose=problem.truth.poses[0], start_cov=START_COV)
    lag = smoother(window_s=10.0, **kw)
    rl = lag.run(*args, start_pose=problem.truth.poses[0], start_cov=START_COV)
    assert lag.n_marginalised_ > 0.7 * lag.n_nodes_
    d = rl.trajectory.poses - rb.trajectory.poses
    d[:, 2] = wrap_angle(d[:, 2])
    assert np.abs(d[:, :2]).max() < 0.02 and np.abs(d[:, 2]).max() < 0.005
    for lid, lm in rb.landmarks.items():
        assert np.hypot(*(rl.landmarks[lid].mean_xy - lm.mean_xy)) < 0.02
        np.testing.assert_allclose(rl.landmarks[lid].cov, lm.cov, rtol=0.1, atol=0.05 * np.abs(lm.cov).max())
    for k in range(0, lag.n_nodes_, 50):
        scale = np.abs(batch.node_covs_[k]).max()
        np.testing.assert_allclose(lag.node_covs_[k], batch.node_covs_[k], rtol=0.1, atol=0.05 * scale)
    # the window never holds more than window_s + solve_every_s of keyframes
    t = lag._t_nodes
    assert lag.graph_.n_active - lag.graph_.n_first <= np.count_nonzero(t >= t[-1] - 16.0)


def test_gauge_basis_is_the_tangent_of_moving_the_whole_map(rng):
    """Columns of ``_gauge_basis``: the derivatives of the pose and of the inverse-depth landmarks (fixed
    centres) when the whole map is shifted along x, along y, and turned about the origin."""
    pose = np.array([1.5, -2.0, 0.7])
    centres = rng.uniform(-3, 3, (4, 2))
    lms = np.column_stack([rng.uniform(-np.pi, np.pi, 4), rng.uniform(0.1, 0.8, 4)])
    points, _ = inverse_depth_points(centres, lms)

    def moved(x):  # [dx, dy, dtheta] applied to the map -> the variables
        c, s = np.cos(x[2]), np.sin(x[2])
        R = np.array([[c, -s], [s, c]])
        p = R @ pose[:2] + x[:2]
        q = points @ R.T + x[:2] - centres
        lm = np.column_stack([np.arctan2(q[:, 1], q[:, 0]), 1.0 / np.hypot(q[:, 0], q[:, 1])])
        return np.concatenate([p, [pose[2] + x[2]], lm.ravel()])

    N = BearingOnlySmoother._gauge_basis(pose, centres, lms)
    np.testing.assert_allclose(N, numeric_jacobian(moved, np.zeros(3)), atol=1e-6)


def test_transported_prior_holds_only_its_start_information_on_moving_the_map(problem):
    """After the estimate moves on from where the marginal prior was formed, the re-expanded prior has
    the same value at the current estimate, and its Jacobian along moves of the whole map at the
    current estimate equals the original's along those moves at the formation point."""
    sm = smoother(window_s=10.0)
    _solve(sm, problem)
    g = sm.graph_
    p = g.prior
    assert p is not None and p.lm.size >= 3
    g.landmarks[p.lm] += np.array([0.05, 0.02])  # the estimate moves on
    g.poses[p.node] += np.array([0.1, -0.05, 0.03])
    x = np.concatenate([g.poses[p.node], g.landmarks[p.lm].ravel()])
    value = p.J @ (x - p.x_lin) + p.r0
    n_lin = sm._gauge_basis(p.x_lin[:3], g.lm_centre[p.lm], p.x_lin[3:].reshape(-1, 2))
    n_cur = sm._gauge_basis(x[:3], g.lm_centre[p.lm], x[3:].reshape(-1, 2))
    assert np.linalg.norm(p.J @ n_cur - p.J @ n_lin) > 1e-3 * np.linalg.norm(p.J @ n_lin)  # would differ
    sm._transport_prior(g)
    q = g.prior
    np.testing.assert_allclose(q.x_lin, x)
    np.testing.assert_allclose(q.r0, value, atol=1e-12)
    np.testing.assert_allclose(q.J @ n_cur, p.J @ n_lin, atol=1e-9 * np.abs(p.J).max())
    H = p.J.T @ p.J  # a change of shape H-orthogonal to the moves of the whole map keeps its information
    v = np.random.default_rng(0).standard_normal(x.size)
    v -= n_cur @ np.linalg.solve(n_cur.T @ H @ n_cur, n_cur.T @ H @ v)
    np.testing.assert_allclose(q.J @ v, p.J @ v, atol=1e-9 * np.linalg.norm(p.J @ v))
    off = smoother(window_s=10.0, gauge_consistent_prior=False)
    _solve(off, problem)
    before = off.graph_.prior
    off._transport_prior(off.graph_)
    assert off.graph_.prior is before  # switched off: left as formed


def test_fixed_lag_stays_within_ten_percent_of_the_batch_on_mrclam_robot_5(require_dataset):
    """Issue 16 on a real recording: the 180-s fixed lag's final ATE within 10 % of the full batch solve's.
    With the prior as formed (no re-expansion) it was 1.16x (0.491 against 0.424 m, 2026-12-21): the
    map turned by a further 1.2 degrees over the run."""
    from visnav.pipelines.slam_smoother import make_smoother, mrclam_inputs, mrclam_smoother_settings

    odo, meas, start, truth, _ = mrclam_inputs(require_dataset("MRCLAM_Dataset6"), 5)
    errors = {}
    for label, kw in (("lag", {}), ("batch", {"window_s": None})):
        sm = make_smoother(mrclam_smoother_settings(), **kw)
        res = sm.run(odo, meas.t_s, meas.subject, meas.bearing_rad, start_pose=start, start_cov=START_COV)
        est = res.trajectory.slice_time(truth.t_s[0], truth.t_s[-1])
        errors[label] = ate(truth.interpolate(est.t_s), est, align=False).rmse_m
    assert errors["lag"] <= 1.1 * errors["batch"], errors  # measured 0.427 against 0.424 m


def test_a_landmark_seen_from_one_place_corrects_the_heading():
    """Turning on the spot with a 10 % over-turning odometry, one landmark in view at every turn, never
    from anywhere else: with no baseline it cannot be triangulated, yet its bearings fix the heading."""
    dt, turn_rate = 0.05, 0.3
    t = np.arange(0.0, 60.0, dt)
    theta = turn_rate * t
    odo = OdometryLog(t, np.zeros(t.size), np.full(t.size, turn_rate / 0.9))
    lm = np.array([3.0, 1.0])
    keep = np.arange(0, t.size, 4)
    b = wrap_angle(np.arctan2(lm[1], lm[0]) - theta[keep])
    seen = np.abs(b) < 0.5
    rng = np.random.default_rng(3)
    z = b[seen] + 0.01 * rng.standard_normal(seen.sum())
    motion = RateOdometryModel(
        k_ds=0.01, k_dth=0.05, k_dth_ds=0.0, k_dt_v=0.002, k_dt_w=0.005, k_dth_spot=0.2
    )
    sm = BearingOnlySmoother(bearing_sigma_rad=0.01, motion=motion)
    res = sm.run(odo, t[keep][seen], np.full(seen.sum(), 7), z, start_pose=[0, 0, 0], start_cov=START_COV)
    err = np.abs(wrap_angle(res.trajectory.poses[:, 2] - theta))
    dead = np.abs(wrap_angle(turn_rate / 0.9 * t - theta))
    last_seen = t[keep][seen][-1]
    assert dead[t <= last_seen].max() > 1.0  # the odometry is off by more than a radian
    assert err[t <= last_seen].max() < 0.05
    assert not res.landmarks[7].registered  # its position is not known: not part of the map


def _relabelled(problem, when):
    """Eight bearings of other landmarks in ``when`` reported as landmark 14 (wrong recognitions,
    anywhere in the +-0.6 rad image, drawn from a seeded Generator)."""
    rng = np.random.default_rng(7)
    ids, z = problem.ids.copy(), problem.z.copy()
    wrong = np.flatnonzero((ids != 14) & when(problem.t))[::5][:8]
    ids[wrong] = 14
    z[wrong] = rng.uniform(-0.6, 0.6, wrong.size)
    return ids, z, wrong


def _landmark_error(problem, ids, z, lid, **kw):
    res = _solve(smoother(**kw), problem, ids, z)
    return float(np.hypot(*(res.landmarks[lid].mean_xy - problem.landmarks[lid]))), res


def test_robust_loss_rejects_wrong_identities(problem):
    """Wrong identities after the landmark is mapped, without the validation gate: the Huber loss keeps
    it, least squares bends."""
    ids, z, wrong = _relabelled(problem, lambda t: t > 30.0)
    assert len(wrong) == 8
    err_huber, res = _landmark_error(problem, ids, z, 14, loss="huber", gate_probability=None)
    err_ls, _ = _landmark_error(problem, ids, z, 14, loss="linear", gate_probability=None)
    assert res.stats.n_rejected_gate >= len(wrong)
    assert err_huber < 0.1
    assert err_ls > 1.5 * err_huber


def test_validation_gate_refuses_wrong_identities_before_they_enter(problem):
    """The same wrong identities with the gate (default 0.999): refused on arrival, so even plain least
    squares keeps the landmark, and the correct bearings all enter."""
    ids, z, wrong = _relabelled(problem, lambda t: t > 30.0)
    sm = smoother(loss="linear")
    res = _solve(sm, problem, ids, z)
    n_true = int(np.count_nonzero(ids == 14)) - len(wrong)
    assert len(wrong) - 2 <= sm.graph_.n_gated <= len(wrong) + 0.01 * n_true  # wrong ones, few true
    err_gate = float(np.hypot(*(res.landmarks[14].mean_xy - problem.landmarks[14])))
    err_ls, _ = _landmark_error(problem, ids, z, 14, loss="linear", gate_probability=None)
    assert err_gate < 0.1
    assert err_ls > 1.5 * err_gate


def test_gate_probability_is_checked():
    for bad in (0.0, 1.0, 1.5, "high"):
        with pytest.raises(ConfigError, match="gate_probability"):
            BearingOnlySmoother(gate_probability=bad)


def test_wrong_identities_among_the_first_bearings_do_not_place_the_landmark(problem):
    """The first eight bearings reported as landmark 14 are wrong identities: they never agree, so the
    landmark waits (counted in ``n_rejected_init``) and enters on its true bearings, even with plain least
    squares."""
    ids, z, wrong = _relabelled(problem, lambda t: t < 15.0)
    assert np.array_equal(np.flatnonzero(ids == 14)[:8], wrong)
    err, res = _landmark_error(problem, ids, z, 14, loss="linear")
    assert res.stats.n_rejected_init >= len(wrong)
    assert err < 0.1


def test_bearings_waiting_for_agreement_do_not_outlive_the_window(problem):
    """A landmark whose first bearings disagree, then goes unseen for longer than the window: the waiting
    bearings of marginalised keyframes are dropped, not added to a graph that no longer has their poses."""
    ids, z = problem.ids.copy(), problem.z.copy()
    lid = 14
    seen = np.flatnonzero(ids == lid)
    early = seen[problem.t[seen] < 20.0]
    z[early[::2]] += 0.5  # every other early bearing a wrong reading: no three agree
    late = seen[(problem.t[seen] >= 20.0) & (problem.t[seen] < 45.0)]
    ids[late] = 99  # unseen from 20 s to 45 s (under another, never-agreeing id: gone)
    z[late] = np.random.default_rng(1).uniform(-0.6, 0.6, late.size)
    res = _solve(smoother(window_s=10.0), problem, ids, z)
    assert res.stats.n_rejected_init > 0
    if lid in res.landmarks:
        assert np.hypot(*(res.landmarks[lid].mean_xy - problem.landmarks[lid])) < 0.3


def test_nan_bearing_is_a_counted_rejection(problem):
    z = problem.z.copy()
    z[[5, 50]] = np.nan
    sm = smoother()
    res = _solve(sm, problem, z=z)
    assert res.stats.n_rejected_invalid == 2
    assert np.all(np.isfinite(res.trajectory.poses))
    assert all(np.all(np.isfinite(lm.cov)) for lm in res.landmarks.values())


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"loss": "l2"}, "loss"),
        ({"bearing_sigma_rad": -1.0}, "bearing_sigma_rad"),
        ({"online_iterations": 1.5}, "online_iterations"),
        ({"window_s": -5.0}, "window_s"),
        ({"sigma_rho": 0.0}, "sigma_rho"),
    ],
)
def test_bad_configuration_is_a_clear_error(kwargs, match):
    with pytest.raises(ConfigError, match=match):
        smoother(**kwargs)


def test_corrupt_input_is_a_clear_error(problem):
    sm = smoother()
    kw = {"start_pose": problem.truth.poses[0], "start_cov": START_COV}
    with pytest.raises(ConfigError, match="differ in length"):
        sm.run(problem.odometry, problem.t, problem.ids[:-1], problem.z, **kw)
    with pytest.raises(ConfigError, match="non-decreasing"):
        sm.run(problem.odometry, problem.t[::-1], problem.ids, problem.z, **kw)
    with pytest.raises(ConfigError, match="start pose"):
        sm.run(
            problem.odometry,
            problem.t,
            problem.ids,
            problem.z,
            start_pose=[0, np.nan, 0],
            start_cov=START_COV,
        )
    with pytest.raises(ConfigError, match="positive definite"):
        sm.run(
            problem.odometry, problem.t, problem.ids, problem.z, start_pose=[0, 0, 0], start_cov=-START_COV
        )


def test_deterministic(problem, solved):
    _, res = solved
    again = _solve(smoother(), problem)
    np.testing.assert_array_equal(again.trajectory.poses, res.trajectory.poses)
    for lid, lm in res.landmarks.items():
        np.testing.assert_array_equal(again.landmarks[lid].mean_xy, lm.mean_xy)


# ------------------------------------------------------------------------------------------ data and CLI
def test_mrclam_short_slice(require_dataset):
    from visnav.pipelines.slam_smoother import smoother_on_mrclam

    folder = require_dataset("MRCLAM_Dataset6")
    run = smoother_on_mrclam(folder, 3, max_time_s=150.0)
    m = run.metrics
    assert m["estimator"] == "smoother"
    assert m["n_landmarks"] >= 4
    assert m["ate_rmse_m"] < 0.6 * m["ate_rmse_odometry_m"]  # measured 0.20 against 0.70 dead reckoning
    assert m["realtime_factor"] > 1.0
    assert np.all(np.isfinite(run.result.trajectory.poses))


def test_cli_smoother_writes_the_run_folder(require_dataset, tmp_path):
    from visnav.cli import main

    folder = require_dataset("MRCLAM_Dataset6")
    out = tmp_path / "run"
    with pytest.raises(SystemExit) as exc:
        main(
            [
                "slam",
                "--dataset",
                "mrclam",
                "--sequence",
                str(folder),
                "--robot",
                "2",
                "--max-time",
                "60",
                "--estimator",
                "smoother",
                "--out",
                str(out),
            ]
        )
    assert exc.value.code == 0
    metrics = json.loads((out / "metrics.json").read_text())
    for key in (
        "ate_rmse_m",
        "ate_rmse_aligned_m",
        "ate_rmse_odometry_m",
        "final_heading_error_deg",
        "landmark_rmse_m",
        "n_landmarks",
        "nees_mean",
        "rejected_observations",
        "update_us_median",
        "realtime_factor",
        "init_mode",
        "ate_rmse_online_m",
    ):
        assert key in metrics, key
    landmarks = json.loads((out / "landmarks.json").read_text())
    assert all(np.shape(lm["cov_m2"]) == (2, 2) for lm in landmarks["landmarks"])
    for name in ("trajectory_est.tum", "trajectory_gt.tum", "slam.png"):
        assert (out / name).is_file()


def test_cli_rejects_an_unknown_estimator(capsys):
    from visnav.cli import main

    with pytest.raises(SystemExit) as exc:
        main(["slam", "--dataset", "mrclam", "--estimator", "ukf"])
    assert exc.value.code == 2
    assert "--estimator" in capsys.readouterr().err


def test_living_room_one_lap_geometry():
    from visnav.pipelines.slam_smoother import smoother_on_living_room

    _, run = smoother_on_living_room(seed=1, laps=1, bearings="geometry")
    m = run.metrics
    assert m["ate_rmse_m"] < 0.5 * m["ate_rmse_odometry_m"]
    assert m["final_heading_error_deg"] < m["final_heading_error_odometry_deg"]
    assert m["n_landmarks"] >= 6
    assert m["realtime_factor"] <= m["realtime_factor_slam_only"]
