"""GTSAM bearing-only reference: triangulation, a synthetic loop, a landmark seen from one place, a short
MRCLAM segment, and visnav's smoother against GTSAM on one problem.

GTSAM is the ``ref`` extra (in ``dev``, so CI has it): a test that needs it skips when it is missing,
and fails under ``VISNAV_REQUIRE_DATA=1``.
"""

from __future__ import annotations

import os
from dataclasses import dataclass

import numpy as np
import pytest

from visnav.errors import ConfigError
from visnav.estimation import integrate_odometry
from visnav.geometry import wrap_angle
from visnav.sensors import OdometryLog, RangeBearingLog
from visnav.slam.gtsam_reference import GtsamBearingSlam, ray_relative_sigma, triangulate_bearings


@pytest.fixture
def gtsam():
    """The gtsam module; skips without it, fails without it under VISNAV_REQUIRE_DATA=1."""
    try:
        import gtsam
    except ImportError as exc:
        message = f"gtsam (the ref extra) is not installed ({exc})"
        if os.environ.get("VISNAV_REQUIRE_DATA") == "1":
            pytest.fail(message + "; VISNAV_REQUIRE_DATA=1 makes this an error")
        pytest.skip(message)
    return gtsam


LANDMARKS = np.array([[5.0, 5.0], [-5.0, 4.0], [4.0, -5.0], [-4.0, -4.0], [0.0, 6.5], [6.5, 0.0]])


def _circle_world(rng, odo_bias=0.0, bearing_sigma=0.01):
    """Robot on a 3 m circle for 60 s, 60-degree half field of view, biased noisy odometry."""
    t = np.arange(0.0, 60.0, 0.05)
    v, w = np.full(t.size, 0.5), np.full(t.size, 0.5 / 3.0)
    truth = integrate_odometry(OdometryLog(t, v, w), (3.0, 0.0, np.pi / 2))
    tm, sub, z = [], [], []
    for k in range(0, t.size, 4):
        x, y, th = truth.poses[k]
        b = wrap_angle(np.arctan2(LANDMARKS[:, 1] - y, LANDMARKS[:, 0] - x) - th)
        for j in np.flatnonzero(np.abs(b) < np.pi / 3):
            tm.append(t[k])
            sub.append(j + 10)
            z.append(b[j] + rng.normal(0.0, bearing_sigma))
    meas = RangeBearingLog(np.array(tm), np.array(sub), np.full(len(tm), np.nan), np.array(z))
    odo = OdometryLog(t, v + rng.normal(0, 0.02, t.size), w + odo_bias + rng.normal(0, 0.02, t.size))
    return truth, odo, meas


def test_triangulation_recovers_a_point():
    point = np.array([2.0, 3.0])
    poses = np.array([[0.0, 0.0, 0.3], [1.0, 0.0, -0.2], [2.5, 0.5, 1.0]])
    bearings = np.arctan2(point[1] - poses[:, 1], point[0] - poses[:, 0]) - poses[:, 2]
    x, parallax, rms, depths = triangulate_bearings(poses, bearings)
    assert np.allclose(x, point) and rms < 1e-9 and np.all(depths > 0)
    assert parallax == pytest.approx(np.ptp(np.arctan2(poses[:, 1] - 3.0, poses[:, 0] - 2.0)))
    # rays from one position (the robot turning on the spot) have no parallax
    same = np.array([[0.0, 0.0, 0.0], [0.0, 0.0, 0.5]])
    _, par0, _, _ = triangulate_bearings(same, [0.4, -0.1])
    assert par0 < 1e-6


def test_synthetic_loop_beats_dead_reckoning(rng, gtsam):
    truth, odo, meas = _circle_world(rng, odo_bias=0.02)
    result = GtsamBearingSlam(sigma_bearing_rad=0.01).run(odo, meas, truth.poses[0])
    gt = truth.interpolate(result.trajectory.t_s)
    err = np.sqrt(np.mean(np.sum((gt.xy - result.trajectory.xy) ** 2, axis=1)))
    dead = integrate_odometry(odo, truth.poses[0]).interpolate(result.trajectory.t_s)
    err_dead = np.sqrt(np.mean(np.sum((gt.xy - dead.xy) ** 2, axis=1)))
    assert result.n_landmarks == 6
    assert err < 0.25 < err_dead
    assert err < 0.3 * err_dead
    lm_err = [np.linalg.norm(result.landmarks[i] - LANDMARKS[i - 10]) for i in result.landmarks]
    assert max(lm_err) < 0.5
    assert result.n_bearings_used + result.n_bearings_never_used + result.n_bearings_buffered_dropped == (
        result.n_bearings
    )
    assert all(np.all(np.linalg.eigvalsh(c) > 0) for c in result.landmark_cov.values())


def test_same_inputs_same_result(rng, gtsam):
    truth, odo, meas = _circle_world(rng)
    slam = GtsamBearingSlam(sigma_bearing_rad=0.01, batch_refine=False)
    a = slam.run(odo, meas, truth.poses[0])
    b = slam.run(odo, meas, truth.poses[0])
    assert np.array_equal(a.trajectory.poses, b.trajectory.poses)


def test_bad_config_and_start(gtsam):
    with pytest.raises(ConfigError):
        GtsamBearingSlam(sigma_bearing_rad=0.0)
    with pytest.raises(ConfigError):
        GtsamBearingSlam(init_min_sightings=1)
    t = np.arange(0.0, 5.0, 0.1)
    odo = OdometryLog(t, np.zeros(t.size), np.zeros(t.size))
    empty = RangeBearingLog(np.zeros(0), np.zeros(0, int), np.zeros(0), np.zeros(0))
    with pytest.raises(ConfigError, match="start_pose"):
        GtsamBearingSlam().run(odo, empty, [np.nan, 0, 0])
    with pytest.raises(ConfigError, match="t_start_s"):
        GtsamBearingSlam().run(odo, empty, [0, 0, 0], t_start_s=99.0)


def test_mrclam_segment(require_dataset, gtsam):
    from visnav.pipelines.gtsam_reference import run_gtsam_mrclam

    folder = require_dataset("MRCLAM_Dataset6")
    run = run_gtsam_mrclam(folder, 3, duration_s=150.0)
    m = run.metrics
    # 150 s of robot 3: dead reckoning drifts by metres over the full run; the reference stays close
    assert m["n_landmarks"] >= 5
    assert m["ate_rmse_m"] < 0.4 and m["ate_rmse_aligned_m"] < m["ate_rmse_m"] + 1e-9


def test_missing_gtsam_is_a_clear_error(monkeypatch):
    import sys

    from visnav.slam.gtsam_reference import GtsamUnavailableError

    monkeypatch.setitem(sys.modules, "gtsam", None)
    t = np.arange(0.0, 5.0, 0.1)
    odo = OdometryLog(t, np.zeros(t.size), np.zeros(t.size))
    empty = RangeBearingLog(np.zeros(0), np.zeros(0, int), np.zeros(0), np.zeros(0))
    with pytest.raises(GtsamUnavailableError, match=r"visnav\[ref\]"):
        GtsamBearingSlam().run(odo, empty, [0.0, 0.0, 0.0])


def test_no_bearings_gives_dead_reckoning(gtsam):
    t = np.arange(0.0, 5.0, 0.1)
    odo = OdometryLog(t, np.full(t.size, 0.2), np.full(t.size, 0.1))
    empty = RangeBearingLog(np.zeros(0), np.zeros(0, int), np.zeros(0), np.zeros(0))
    result = GtsamBearingSlam().run(odo, empty, [1.0, 2.0, 0.5])
    dead = integrate_odometry(odo, [1.0, 2.0, 0.5]).interpolate(result.trajectory.t_s)
    assert result.n_landmarks == 0 and result.n_bearings == 0
    assert np.allclose(result.trajectory.poses, dead.poses, atol=1e-6)


def _spin_then_circle(rng):
    """10 s turning on the spot at the start, seeing landmark 99 only then (from one place), then the
    circle world of ``_circle_world`` (its times shifted by 10 s)."""
    truth, odo, meas = _circle_world(rng, odo_bias=0.02)
    t_spin = np.arange(0.0, 10.0, 0.05)
    w_spin = np.full(t_spin.size, 0.1)
    start = truth.poses[0] - np.array([0.0, 0.0, 1.0])
    spin = integrate_odometry(OdometryLog(t_spin, np.zeros(t_spin.size), w_spin), start)
    lm99 = start[:2] + 3.0 * np.array([np.cos(start[2] + 0.5), np.sin(start[2] + 0.5)])
    k = np.arange(0, t_spin.size, 4)
    b = wrap_angle(np.arctan2(lm99[1] - spin.poses[k, 1], lm99[0] - spin.poses[k, 0]) - spin.poses[k, 2])
    seen = np.abs(b) < 1.0
    z = b[seen] + rng.normal(0.0, 0.01, seen.sum())
    odo2 = OdometryLog(
        np.concatenate([t_spin, odo.t_s + 10.0]),
        np.concatenate([np.zeros(t_spin.size), odo.v_mps]),
        np.concatenate([w_spin, odo.omega_radps]),
    )
    n = int(seen.sum())
    meas2 = RangeBearingLog(
        np.concatenate([t_spin[k][seen], meas.t_s + 10.0]),
        np.concatenate([np.full(n, 99), meas.subject]),
        np.full(n + len(meas), np.nan),
        np.concatenate([z, meas.bearing_rad]),
    )
    return truth, odo2, meas2, start


def test_ray_relative_sigma():
    point = np.array([3.0, 1.0])
    spread = np.array([[0.0, 0.0, 0.0], [1.0, -1.0, 0.0], [2.0, 0.0, 0.5]])
    z = np.arctan2(point[1] - spread[:, 1], point[0] - spread[:, 0]) - spread[:, 2]
    _, _, _, depths = triangulate_bearings(spread, z)
    assert ray_relative_sigma(spread, z, depths, 0.01, 0.5) < 0.05
    one_place = np.array([[0.0, 0.0, 0.0], [0.0, 0.0, 0.3], [0.0, 0.0, -0.2]])
    z1 = np.arctan2(point[1], point[0]) - one_place[:, 2]
    assert ray_relative_sigma(one_place, z1, np.full(3, 3.16), 0.01, 0.5) == np.inf


def test_a_landmark_seen_from_one_place_stays_out_of_the_graph(rng, gtsam):
    """Landmark 99 is seen only while the robot turns on the spot: its bearings never constrain it, so it
    is never added (it would make iSAM2 stop with IndeterminateSystemException); nothing is refused."""
    truth, odo, meas, start = _spin_then_circle(rng)
    res = GtsamBearingSlam(sigma_bearing_rad=0.01).run(odo, meas, start)
    assert 99 not in res.landmarks and res.refused == {}
    assert sorted(res.landmarks) == [10, 11, 12, 13, 14, 15]
    n99 = int(np.count_nonzero(meas.subject == 99))
    assert res.n_bearings_never_used >= n99
    later = res.trajectory.t_s >= 10.0
    gt = truth.interpolate(res.trajectory.t_s[later] - 10.0)
    assert np.sqrt(np.mean(np.sum((gt.xy - res.trajectory.xy[later]) ** 2, axis=1))) < 0.25


@dataclass(frozen=True)
class _ForcedInit(GtsamBearingSlam):
    """Adds landmark 99 to the graph from its first three bearings, with no test (what GTSAM then does)."""

    def _try_init(self, st, lm):  # noqa: ANN001
        buf = st.buffers[lm]
        if lm != 99 or len(buf) < 3:
            return super()._try_init(st, lm)
        p, z = st.current, buf[0][1]
        st.insert(st.L(lm), p[:2] + 3.0 * np.array([np.cos(p[2] + z), np.sin(p[2] + z)]))
        for k, b in buf:
            st.add(self._bearing(st, k, lm, b), lm)
        st.initialised.add(lm)
        st.n_used += len(buf)
        del st.buffers[lm]
        return None


def test_a_landmark_gtsam_refuses_is_taken_out_and_reported(rng, gtsam):
    """Forced into the graph, landmark 99 (seen from one place) makes iSAM2 raise
    IndeterminateSystemException; the reference takes it out with its bearings, rebuilds, finishes the
    run and reports it; the rest of the estimate is as good as without it."""
    truth, odo, meas, start = _spin_then_circle(rng)
    res = _ForcedInit(sigma_bearing_rad=0.01).run(odo, meas, start)
    assert list(res.refused) == [99] and "Indeterminate" in res.refused[99]
    n99 = int(np.count_nonzero(meas.subject == 99))
    assert res.n_bearings_refused == n99
    assert 99 not in res.landmarks and sorted(res.landmarks) == [10, 11, 12, 13, 14, 15]
    later = res.trajectory.t_s >= 10.0
    gt = truth.interpolate(res.trajectory.t_s[later] - 10.0)
    assert np.sqrt(np.mean(np.sum((gt.xy - res.trajectory.xy[later]) ** 2, axis=1))) < 0.25


def _custom_between(gtsam, key_a, key_b, z, cov):  # noqa: ANN001
    """visnav's between factor ``relative(a, b) - z`` (vector difference, angle wrapped) as a GTSAM
    CustomFactor, Jacobians in GTSAM's local (body-frame) coordinates of each Pose2."""
    from visnav.slam.factors import between_error

    def error(this, values, jacobians):  # noqa: ANN001
        a, b = values.atPose2(this.keys()[0]), values.atPose2(this.keys()[1])
        pa, pb = np.array([[a.x(), a.y(), a.theta()]]), np.array([[b.x(), b.y(), b.theta()]])
        e, j_a, j_b = between_error(pa, pb, z[None])
        if jacobians is not None:
            for i, (p, J) in enumerate(((pa, j_a), (pb, j_b))):
                c, s = np.cos(p[0, 2]), np.sin(p[0, 2])
                local = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])  # d world / d local
                jacobians[i] = J[0] @ local
        return e[0]

    return gtsam.CustomFactor(gtsam.noiseModel.Gaussian.Covariance(cov), [key_a, key_b], error)


def test_visnav_smoother_and_gtsam_agree_on_one_problem(gtsam):
    """The same factor graph (visnav's start prior, odometry between-factors with their full covariances,
    bearing factors, plain least squares, a negligible depth prior) solved by visnav's smoother (batch) and
    by GTSAM's Levenberg-Marquardt: the two estimates agree to a millimetre."""
    from gtsam.symbol_shorthand import L, X

    from visnav.slam.factors import inverse_depth_points
    from visnav.slam.models import RateOdometryModel
    from visnav.slam.smoother import BearingOnlySmoother

    truth, odo, meas = _circle_world(np.random.default_rng(4), odo_bias=0.02)
    keep = meas.t_s <= 30.0
    start_cov = np.diag([1e-6, 1e-6, 1e-6])
    motion = RateOdometryModel(k_ds=0.05, k_dth=0.05, k_dth_ds=0.05, k_dt_v=0.01, k_dt_w=0.01)
    sm = BearingOnlySmoother(
        bearing_sigma_rad=0.01,
        motion=motion,
        loss="linear",
        window_s=None,
        sigma_rho=1e6,
        max_iterations=100,
        tolerance=1e-12,
    )
    t_odo = odo.t_s <= 30.0
    odo30 = OdometryLog(odo.t_s[t_odo], odo.v_mps[t_odo], odo.omega_radps[t_odo])
    res = sm.run(
        odo30,
        meas.t_s[keep],
        meas.subject[keep],
        meas.bearing_rad[keep],
        start_pose=truth.poses[0],
        start_cov=start_cov,
    )
    g, btw = sm.graph_, sm.between_
    points, _ = inverse_depth_points(g.lm_centre, g.landmarks)
    graph, values = gtsam.NonlinearFactorGraph(), gtsam.Values()
    graph.add(
        gtsam.PriorFactorPose2(
            X(0), gtsam.Pose2(*truth.poses[0]), gtsam.noiseModel.Gaussian.Covariance(start_cov)
        )
    )
    for k in range(g.n_active):
        values.insert(X(k), gtsam.Pose2(*(g.poses[k] + [0.05, -0.05, 0.02])))  # start off the solution
        if k:
            graph.add(_custom_between(gtsam, X(k - 1), X(k), btw.z[k - 1], btw.cov[k - 1]))
    noise = gtsam.noiseModel.Isotropic.Sigma(1, 0.01)
    f_pose, f_lm, f_z = (np.concatenate(a) for a in (g.all_pose, g.all_lm, g.all_z))
    for k, j, z in zip(f_pose.tolist(), f_lm.tolist(), f_z.tolist(), strict=True):
        graph.add(gtsam.BearingFactor2D(X(k), L(g.landmark_ids[j]), gtsam.Rot2(z), noise))
    for j, lid in enumerate(g.landmark_ids):
        values.insert(L(lid), points[j] + [0.1, -0.1])
    params = gtsam.LevenbergMarquardtParams()
    params.setRelativeErrorTol(1e-14)
    params.setAbsoluteErrorTol(1e-14)
    params.setMaxIterations(200)
    out = gtsam.LevenbergMarquardtOptimizer(graph, values, params).optimize()
    poses = np.array([[p.x(), p.y(), p.theta()] for p in (out.atPose2(X(k)) for k in range(g.n_active))])
    d = poses - g.poses[: g.n_active]
    d[:, 2] = wrap_angle(d[:, 2])
    assert len(g.landmark_ids) == 6
    assert np.abs(d[:, :2]).max() < 1e-3 and np.abs(d[:, 2]).max() < 1e-3
    lm_diff = [np.hypot(*(np.asarray(out.atPoint2(L(i))) - res.landmarks[i].mean_xy)) for i in g.landmark_ids]
    assert max(lm_diff) < 1e-3, lm_diff
