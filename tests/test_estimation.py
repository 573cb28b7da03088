"""EKF, models, particles and consistency statistics against independent dense maths."""

import numpy as np
import pytest

import visnav.estimation.ekf as ekf_module
from visnav.errors import ConfigError
from visnav.estimation import (
    EKF,
    BearingModel,
    Noise,
    ParticleSet,
    RangeBearingModel,
    UnicycleModel,
    chi2_band,
    consistency_test,
    integrate_odometry,
    nees,
    systematic_resample,
)
from visnav.estimation.reference import dense_joseph_update, dense_update
from visnav.geometry import wrap_angle
from visnav.sensors import OdometryLog


def _random_spd(rng, n, scale=1.0):
    A = rng.normal(size=(n, n))
    return scale * (A @ A.T / n + 0.1 * np.eye(n))


def _random_ekf(rng, n_landmarks, *, joseph=False):
    n = 3 + 2 * n_landmarks
    P = _random_spd(rng, n, 0.2)
    x = np.concatenate(
        [rng.normal(size=2), [rng.uniform(-np.pi, np.pi)], rng.uniform(-8, 8, 2 * n_landmarks)]
    )
    ekf = EKF(x[:3], P[:3, :3], joseph=joseph)
    for i in range(n_landmarks):
        s = 3 + 2 * i
        ekf.add_landmark(100 + i, x[s : s + 2], P[s : s + 2, s : s + 2], cross_cov=P[s : s + 2, :s])
    return ekf, x, P


def _dense_H(model, x, n, start):
    H_r, H_l = model.jacobians(x[:3], x[start : start + 2])
    H = np.zeros((model.dim, n))
    H[:, :3] = H_r
    H[:, start : start + 2] = H_l
    return H


@pytest.fixture(params=["full", "lower"])
def storage(request, monkeypatch):
    """Run a test on both covariance layouts: full symmetric (small n) and BLAS lower triangle."""
    if request.param == "lower":
        monkeypatch.setattr(ekf_module, "DENSE_MAX_N", 0)
    return request.param


@pytest.mark.parametrize("joseph", [False, True])
@pytest.mark.parametrize(
    "model", [BearingModel(sigma_rad=0.05), RangeBearingModel(sigma_range_m=0.1, sigma_bearing_rad=0.03)]
)
@pytest.mark.parametrize("seed", range(8))
def test_update_equals_dense_textbook(seed, model, joseph, storage):
    rng = np.random.default_rng(seed)
    n_lm = int(rng.integers(1, 15))
    ekf, x, P = _random_ekf(rng, n_lm, joseph=joseph)
    assert np.allclose(ekf.P, P, atol=1e-14)
    lm = int(rng.integers(n_lm))
    start = 3 + 2 * lm
    z_true = model.predict(x[:3], x[start : start + 2])
    z = z_true + rng.normal(scale=0.05, size=model.dim)
    result = ekf.update(z, model, landmark_id=100 + lm)
    H = _dense_H(model, x, P.shape[0], start)
    reference = dense_joseph_update if joseph else dense_update
    x_ref, P_ref = reference(x, P, model.residual(z, z_true), H, model.noise_cov())
    x_ref[2] = wrap_angle(x_ref[2])
    assert result.accepted
    np.testing.assert_allclose(ekf.x, x_ref, atol=1e-9, rtol=0)
    np.testing.assert_allclose(ekf.P, P_ref, atol=1e-9, rtol=0)


@pytest.mark.parametrize("seed", range(5))
def test_predict_equals_dense_propagation(seed, storage):
    rng = np.random.default_rng(seed)
    ekf, x, P = _random_ekf(rng, 4)
    motion = UnicycleModel(sigma_v_mps=0.05, sigma_omega_radps=0.02, alpha_v=0.1)
    u, dt = np.array([0.4, 0.3]), 0.1
    F_x, F_u = motion.jacobians(x[:3], u, dt)
    G = np.eye(P.shape[0])
    G[:3, :3] = F_x
    P_ref = G @ P @ G.T
    P_ref[:3, :3] += F_u @ motion.control_cov(u, dt) @ F_u.T
    ekf.predict(motion, u, dt)
    np.testing.assert_allclose(ekf.robot_mean, motion.predict(x[:3], u, dt), atol=1e-12)
    np.testing.assert_allclose(ekf.x[3:], x[3:], atol=0)
    np.testing.assert_allclose(ekf.P, P_ref, atol=1e-12)


class _DenseReference:
    """The textbook filter, kept beside the EKF: full P, full H, Joseph update, dense propagation."""

    def __init__(self, ekf: EKF) -> None:
        self.x, self.P = ekf.x.copy(), np.array(ekf.P)

    def predict(self, motion, u, dt):
        F_x, F_u = motion.jacobians(self.x[:3], u, dt)
        G = np.eye(self.x.size)
        G[:3, :3] = F_x
        self.x[:3] = motion.predict(self.x[:3], u, dt)
        self.P = G @ self.P @ G.T
        self.P[:3, :3] += F_u @ motion.control_cov(u, dt) @ F_u.T

    def update(self, z, model, start):
        lm = self.x[start : start + 2]
        H = _dense_H(model, self.x, self.x.size, start)
        nu = model.residual(z, model.predict(self.x[:3], lm))
        self.x, self.P = dense_joseph_update(self.x, self.P, nu, H, model.noise_cov())
        self.x[2] = wrap_angle(self.x[2])


def test_covariance_stays_symmetric_and_matches_dense_textbook_over_1e5_steps():
    """10^5 predictions and updates on the paper-sized map: the stored full matrix stays exactly
    symmetric (not mirrored on read: the storage itself) and positive definite, and the filter
    follows a dense textbook filter fed the same data to round-off."""
    rng = np.random.default_rng(7)
    ekf = EKF([0.0, 0.0, 0.0], np.diag([1e-4, 1e-4, 1e-5]))
    bearing = BearingModel(sigma_rad=np.deg2rad(1.0))
    range_bearing = RangeBearingModel(sigma_range_m=0.05, sigma_bearing_rad=0.01)
    motion = UnicycleModel(sigma_v_mps=0.02, sigma_omega_radps=0.02)
    lm_true = rng.uniform(-5, 5, size=(6, 2))
    for i, p in enumerate(lm_true):
        ekf.add_landmark(i, p + rng.normal(scale=0.3, size=2), 0.09 * np.eye(2))
    reference = _DenseReference(ekf)
    for step in range(100_000):
        if step % 2 == 0:
            u = rng.normal([0.3, 0.0], [0.1, 0.5])
            ekf.predict(motion, u, 0.05)
            reference.predict(motion, u, 0.05)
        else:
            lm = int(rng.integers(6))
            model = bearing if step % 4 == 1 else range_bearing
            z = model.predict(ekf.robot_mean, lm_true[lm]) + rng.normal(scale=0.01, size=model.dim)
            ekf.update(z, model, landmark_id=lm)
            reference.update(z, model, 3 + 2 * lm)
        if step % 10_000 == 9_999:
            stored = ekf._L  # the storage itself: reading ekf.P would mirror it first
            assert ekf._upper_valid and np.array_equal(stored, stored.T), step
            assert np.linalg.eigvalsh(stored).min() > 0
            np.testing.assert_allclose(stored, reference.P, rtol=1e-6, atol=1e-12)
            np.testing.assert_allclose(ekf.x, reference.x, rtol=1e-9, atol=1e-9)


def test_lower_triangle_storage_matches_dense_textbook_over_many_updates(monkeypatch):
    """The large-state layout (lower triangle, BLAS; forced here at n = 43 by lowering the
    threshold) over 4000 steps, against the same dense reference."""
    monkeypatch.setattr(ekf_module, "DENSE_MAX_N", 0)
    rng = np.random.default_rng(8)
    n_landmarks = 20
    ekf, x, P = _random_ekf(rng, n_landmarks)
    bearing = BearingModel(sigma_rad=0.02)
    motion = UnicycleModel(sigma_v_mps=0.02, sigma_omega_radps=0.02)
    reference = _DenseReference(ekf)
    for step in range(4000):
        if step % 2 == 0:
            ekf.predict(motion, [0.2, 0.1], 0.1)
            reference.predict(motion, np.array([0.2, 0.1]), 0.1)
        else:
            lm = int(rng.integers(n_landmarks))
            s = 3 + 2 * lm
            z = bearing.predict(reference.x[:3], reference.x[s : s + 2]) + rng.normal(scale=0.02, size=1)
            ekf.update(z, bearing, landmark_id=100 + lm)
            reference.update(z, bearing, s)
    assert not ekf._upper_valid  # the BLAS path updates the lower triangle only ...
    P_read = np.array(ekf.P)  # ... and reading P mirrors it
    assert np.array_equal(P_read, P_read.T)
    np.testing.assert_allclose(P_read, reference.P, rtol=1e-6, atol=1e-10)
    np.testing.assert_allclose(ekf.x, reference.x, rtol=1e-8, atol=1e-8)


def test_gate_rejects_ten_sigma_outlier_and_keeps_state():
    model = BearingModel(sigma_rad=0.01)

    def make():
        ekf = EKF([0.0, 0.0, 0.0], np.diag([0.01, 0.01, 0.001]))
        ekf.add_landmark(1, [3.0, 0.0], 0.01 * np.eye(2))
        return ekf

    z_pred = model.predict(np.zeros(3), np.array([3.0, 0.0]))
    s = np.sqrt(make().update(z_pred, model, 1).innovation_cov[0, 0])
    ekf = make()
    x0, P0 = ekf.x.copy(), np.array(ekf.P)
    result = ekf.update(z_pred + 10 * s, model, 1, gate_probability=0.99)
    assert not result and result.nis == pytest.approx(100.0, rel=1e-6)
    np.testing.assert_array_equal(ekf.x, x0)
    np.testing.assert_array_equal(ekf.P, P0)
    assert make().update(z_pred + 2 * s, model, 1, gate_probability=0.99)


def test_update_and_predict_allocate_no_n_by_n_temporary():
    """At n = 2003 (1000 landmarks) an n x n float64 temporary would be 8 n^2 = 32 MB; one update or
    prediction must allocate a small fraction of that (measured with tracemalloc)."""
    import tracemalloc

    rng = np.random.default_rng(3)
    ekf, _, _ = _random_ekf(rng, 1000)
    n = ekf.n
    models = [
        (BearingModel(sigma_rad=0.1), [0.1], 600),
        (RangeBearingModel(sigma_range_m=0.1, sigma_bearing_rad=0.1), [1.0, 0.1], 1001),
    ]
    motion = UnicycleModel(sigma_v_mps=0.05, sigma_omega_radps=0.05)
    for model, z, lm in models:
        ekf.update(z, model, landmark_id=lm)  # warm up caches
    ekf.predict(motion, [0.3, 0.1], 0.1)
    tracemalloc.start()
    try:
        for model, z, lm in models:
            tracemalloc.reset_peak()
            ekf.update(z, model, landmark_id=lm)
            assert tracemalloc.get_traced_memory()[1] < 0.01 * 8 * n * n, type(model).__name__
        tracemalloc.reset_peak()
        ekf.predict(motion, [0.3, 0.1], 0.1)
        assert tracemalloc.get_traced_memory()[1] < 0.01 * 8 * n * n, "predict"
    finally:
        tracemalloc.stop()


def test_add_and_remove_landmark_keep_other_blocks():
    rng = np.random.default_rng(4)
    ekf, x, P = _random_ekf(rng, 3)
    ekf.remove_landmark(101)
    keep = np.r_[0:5, 7:9]
    np.testing.assert_allclose(ekf.P, P[np.ix_(keep, keep)])
    np.testing.assert_allclose(ekf.x, x[keep])
    np.testing.assert_allclose(ekf.landmark_mean(102), x[7:9])
    assert ekf.landmark_ids == [100, 102]
    with pytest.raises(KeyError, match="101"):
        ekf.landmark_mean(101)
    with pytest.raises(ConfigError, match="already"):
        ekf.add_landmark(100, [0, 0], np.eye(2))


def test_nan_measurement_rejected_with_message():
    ekf = EKF([0.0, 0.0, 0.0], np.eye(3))
    ekf.add_landmark(1, [1.0, 1.0], np.eye(2))
    with pytest.raises(ValueError, match="NaN"):
        ekf.update([np.nan], BearingModel(sigma_rad=0.1), landmark_id=1)
    with pytest.raises(ValueError, match="NaN"):
        ekf.predict(UnicycleModel(), [np.nan, 0.0], 0.1)


def _numeric_jacobian(f, x0, eps=1e-6):
    return np.column_stack([(f(x0 + eps * e) - f(x0 - eps * e)) / (2 * eps) for e in np.eye(x0.size)])


@pytest.mark.parametrize(
    "model", [BearingModel(sigma_rad=0.05), RangeBearingModel(sigma_range_m=0.1, sigma_bearing_rad=0.03)]
)
@pytest.mark.parametrize("seed", range(5))
def test_measurement_jacobians_match_finite_differences(model, seed):
    rng = np.random.default_rng(seed)
    robot = np.array([*rng.normal(size=2), rng.uniform(-3, 3)])
    lm = rng.uniform(-5, 5, 2) + 2.0
    H_r, H_l = model.jacobians(robot, lm)
    np.testing.assert_allclose(H_r, _numeric_jacobian(lambda r: model.predict(r, lm), robot), atol=1e-6)
    np.testing.assert_allclose(H_l, _numeric_jacobian(lambda p: model.predict(robot, p), lm), atol=1e-6)


@pytest.mark.parametrize(
    "u", [(0.5, 0.8), (0.3, -1.2), (0.4, 0.0), (0.0, 0.5), (0.6, 1e-12), (0.6, 4e-3), (0.6, 6e-3)]
)
def test_unicycle_jacobians_match_finite_differences(u):
    motion = UnicycleModel()
    robot, u_arr, dt = np.array([1.0, -2.0, 0.7]), np.array(u), 0.2
    F_x, F_u = motion.jacobians(robot, u_arr, dt)
    np.testing.assert_allclose(
        F_x, _numeric_jacobian(lambda r: motion.predict(r, u_arr, dt), robot), atol=1e-6
    )
    F_num = _numeric_jacobian(lambda c: motion.predict(robot, c, dt), u_arr)
    np.testing.assert_allclose(F_u, F_num, atol=1e-6)


def test_unicycle_straight_limit_is_continuous():
    motion = UnicycleModel()
    robot = np.array([0.0, 0.0, 0.4])
    a = motion.predict(robot, np.array([0.5, 1e-7]), 0.1)
    b = motion.predict(robot, np.array([0.5, 0.0]), 0.1)
    np.testing.assert_allclose(a, b, atol=1e-8)
    F_a = motion.jacobians(robot, np.array([0.5, 1e-6]), 0.1)[1]
    F_b = motion.jacobians(robot, np.array([0.5, 0.0]), 0.1)[1]
    np.testing.assert_allclose(F_a, F_b, atol=1e-6)


def test_integrate_odometry_matches_sequential_model():
    rng = np.random.default_rng(1)
    t = np.cumsum(rng.uniform(0.01, 0.05, 300))
    odo = OdometryLog(t, rng.uniform(0, 0.5, 300), rng.normal(0, 0.8, 300))
    traj = integrate_odometry(odo, (1.0, 2.0, 0.5))
    motion = UnicycleModel()
    pose = np.array([1.0, 2.0, 0.5])
    for i in range(299):
        pose = motion.predict(pose, np.array([odo.v_mps[i], odo.omega_radps[i]]), t[i + 1] - t[i])
    np.testing.assert_allclose(traj.poses[-1], pose, atol=1e-9)


def test_integrate_odometry_constant_twist_is_a_circle():
    t = np.array([0.0, 0.3, 0.35, 1.2, 2.0, 2.01, 3.7])  # irregular steps
    v, w, start = 0.4, 0.9, np.array([1.0, -1.0, 0.3])
    traj = integrate_odometry(OdometryLog(t, np.full(7, v), np.full(7, w)), start)
    centre = start[:2] + v / w * np.array([-np.sin(start[2]), np.cos(start[2])])
    heading = start[2] + w * t
    expected = centre + v / w * np.column_stack([np.sin(heading), -np.cos(heading)])
    np.testing.assert_allclose(traj.xy, expected, atol=1e-12)
    np.testing.assert_allclose(traj.poses[:, 2], wrap_angle(heading), atol=1e-12)


def test_noise_from_sigmas_and_validation():
    n = Noise.from_sigmas(0.1, [0.2, 0.3])
    np.testing.assert_allclose(n.cov, np.diag([0.01, 0.04, 0.09]))
    np.testing.assert_allclose(n.sigmas, [0.1, 0.2, 0.3])
    with pytest.raises(ConfigError, match="sigmas"):
        Noise.from_sigmas(0.1, -1.0)
    with pytest.raises(ConfigError, match="positive definite"):
        Noise.from_covariance([[1.0, 2.0], [2.0, 1.0]])


def test_model_config_errors_name_the_field():
    with pytest.raises(ConfigError, match=r"sigma_rad \(-0.1\) must be"):
        BearingModel(sigma_rad=-0.1)
    with pytest.raises(ConfigError, match="robot_mean"):
        EKF([0.0, 0.0], np.eye(3))


def test_systematic_resample_counts_follow_weights():
    rng = np.random.default_rng(0)
    w = np.array([0.5, 0.25, 0.125, 0.125])
    idx = systematic_resample(w, rng)
    counts = np.bincount(idx, minlength=4)
    # systematic resampling gives each particle floor(N w) or ceil(N w) copies
    assert counts.sum() == 4 and counts[0] == 2 and counts[1] == 1
    assert np.all(np.abs(counts - 4 * w) < 1)
    big = rng.dirichlet(np.ones(100))
    c = np.bincount(systematic_resample(big, rng), minlength=100)
    assert np.all(np.abs(c - 100 * big) < 1)


def test_particle_set_moments_and_ess():
    rng = np.random.default_rng(2)
    states = rng.normal([1.0, -2.0], [0.5, 2.0], size=(5000, 2))
    ps = ParticleSet(states)
    assert ps.effective_sample_size() == pytest.approx(5000)
    np.testing.assert_allclose(ps.mean(), states.mean(axis=0))
    np.testing.assert_allclose(ps.covariance(), np.cov(states.T, bias=True), atol=1e-12)
    ps.reweight(np.where(np.arange(5000) == 3, 0.0, -1e6))
    assert ps.effective_sample_size() == pytest.approx(1.0)
    np.testing.assert_allclose(ps.mean(), states[3])
    ps.resample(rng)
    assert np.all(ps.states == states[3])
    assert ps.effective_sample_size() == pytest.approx(5000)


def test_particle_set_log_weights_do_not_underflow():
    ps = ParticleSet(np.arange(4.0)[:, None], log_weights=[-2000.0, -2001.0, -5000.0, -2000.0])
    w = ps.weights
    assert np.isclose(w.sum(), 1.0) and w[0] == pytest.approx(w[3]) and w[0] > w[1] > 0
    with pytest.raises(ValueError, match="collapsed"):
        ps.reweight(np.full(4, -np.inf))


def test_circular_mean():
    ps = ParticleSet(np.array([[0.0, np.pi - 0.1], [0.0, -np.pi + 0.1]]), angular_dims=(1,))
    assert abs(abs(ps.mean()[1]) - np.pi) < 1e-9


def test_chi2_band_values():
    lo, hi = chi2_band(dof=3, n_runs=1, probability=0.95)
    assert lo == pytest.approx(0.2158, abs=1e-3) and hi == pytest.approx(9.3484, abs=1e-3)
    lo50, hi50 = chi2_band(dof=3, n_runs=50)
    assert lo50 > lo and hi50 < hi and lo50 < 3 < hi50


def _run_localisation(seed, steps=120):
    """EKF localisation with range-bearing to known landmarks; returns per-step robot NEES."""
    rng = np.random.default_rng(seed)
    motion = UnicycleModel(sigma_v_mps=0.02, sigma_omega_radps=0.02)
    model = RangeBearingModel(sigma_range_m=0.05, sigma_bearing_rad=0.02)
    landmarks = np.array([[4.0, 0.0], [0.0, 4.0], [-4.0, 0.0], [0.0, -4.0]])
    P0 = np.diag([0.01, 0.01, 0.001])
    truth = np.array([2.0, 0.0, np.pi / 2])
    ekf = EKF(truth + rng.multivariate_normal(np.zeros(3), P0), P0)
    for i, p in enumerate(landmarks):
        ekf.add_landmark(i, p, 1e-12 * np.eye(2))
    out = []
    u_cmd, dt = np.array([0.3, 0.15]), 0.1
    for _ in range(steps):
        u_true = u_cmd + rng.normal(0, [0.02, 0.02])
        truth = motion.predict(truth, u_true, dt)
        ekf.predict(motion, u_cmd, dt)
        lm = int(rng.integers(4))
        z = model.predict(truth, landmarks[lm]) + rng.normal(0, [0.05, 0.02])
        ekf.update(z, model, landmark_id=lm)
        e = ekf.robot_mean - truth
        e[2] = wrap_angle(e[2])
        out.append(float(nees(e, ekf.robot_cov)))
    return out


def test_nees_monte_carlo_consistency():
    values = np.array([_run_localisation(seed) for seed in range(40)])
    result = consistency_test(values, dof=3)
    assert result.consistent, (result.fraction_inside, result.band, result.mean.mean())
    assert result.band[0] < result.mean.mean() < result.band[1]


class _PaddedMotion:
    """A 3-state motion model lifted to a 5-state robot block whose extra states are constant."""

    control_dim = 2

    def __init__(self, base):
        self.base = base

    def predict(self, robot, u, dt_s):
        return np.concatenate([self.base.predict(robot[:3], u, dt_s), robot[3:]])

    def jacobians(self, robot, u, dt_s):
        F_x3, F_u3 = self.base.jacobians(robot[:3], u, dt_s)
        F_x = np.eye(5)
        F_x[:3, :3] = F_x3
        return F_x, np.vstack([F_u3, np.zeros((2, 2))])

    def control_cov(self, u, dt_s):
        return self.base.control_cov(u, dt_s)


def _extend_robot(rng, ekf3, cross=None):
    """The same state with two extra robot states (coupled to the pose by ``cross`` (2, 3))."""
    extra_cov = _random_spd(rng, 2, 0.05)
    P3 = ekf3.P
    r_cov = np.zeros((5, 5))
    r_cov[:3, :3] = P3[:3, :3]
    r_cov[3:, 3:] = extra_cov
    if cross is not None:
        r_cov[3:, :3] = cross
        r_cov[:3, 3:] = cross.T
    ekf5 = EKF(np.concatenate([ekf3.robot_mean, [1.0, 0.02]]), r_cov)
    for lid in ekf3.landmark_ids:
        s, k = ekf3.landmark_slot(lid)
        cc = np.zeros((k, ekf5.n))
        cc[:, :3] = P3[s : s + k, :3]
        cc[:, 5:] = P3[s : s + k, 3:s]
        ekf5.add_landmark(lid, ekf3.landmark_mean(lid), ekf3.landmark_cov(lid), cross_cov=cc)
    return ekf5


@pytest.mark.parametrize("seed", range(3))
def test_five_state_robot_block_matches_three_when_decoupled(seed):
    rng = np.random.default_rng(seed)
    ekf3, x, _ = _random_ekf(rng, 5)
    ekf5 = _extend_robot(rng, ekf3)
    assert ekf5.robot_dim == 5 and ekf5.robot_cross_cov().shape == (5, ekf5.n)
    extra_before = ekf5.robot_cov[3:, 3:]
    motion = UnicycleModel(sigma_v_mps=0.05, sigma_omega_radps=0.02)
    model = BearingModel(sigma_rad=0.05)
    for step in range(4):
        ekf3.predict(motion, [0.3, 0.2], 0.1)
        ekf5.predict(_PaddedMotion(motion), [0.3, 0.2], 0.1)
        lid = 100 + step
        z = model.predict(ekf3.robot_mean, ekf3.landmark_mean(lid)) + 0.03
        assert ekf3.update(z, model, lid).accepted and ekf5.update(z, model, lid).accepted
    keep = np.r_[0:3, 5 : ekf5.n]
    np.testing.assert_allclose(ekf5.x[keep], ekf3.x, atol=1e-12)
    np.testing.assert_allclose(ekf5.P[np.ix_(keep, keep)], ekf3.P, atol=1e-12)
    np.testing.assert_allclose(ekf5.x[3:5], [1.0, 0.02], atol=0)
    np.testing.assert_allclose(ekf5.robot_cov[3:, 3:], extra_before, atol=1e-15)
    np.testing.assert_allclose(ekf5.P[3:5, keep], 0.0, atol=1e-15)
    assert ekf5.landmark_slot(100) == (5, 2)


@pytest.mark.parametrize("seed", range(3))
def test_pose_only_jacobian_is_zero_padded_for_a_larger_robot_block(seed):
    rng = np.random.default_rng(seed)
    ekf3, _, _ = _random_ekf(rng, 3)
    ekf5 = _extend_robot(rng, ekf3, cross=0.02 * rng.normal(size=(2, 3)))
    x, P = ekf5.x.copy(), ekf5.P.copy()
    model = BearingModel(sigma_rad=0.05)
    s, _ = ekf5.landmark_slot(101)
    z_pred = model.predict(x[:5], x[s : s + 2])
    z = z_pred + 0.04
    assert ekf5.update(z, model, 101).accepted
    H = _dense_H(model, x, P.shape[0], s)  # columns 3, 4 stay zero: the padding
    x_ref, P_ref = dense_update(x, P, model.residual(z, z_pred), H, model.noise_cov())
    np.testing.assert_allclose(ekf5.x, x_ref, atol=1e-9, rtol=0)
    np.testing.assert_allclose(ekf5.P, P_ref, atol=1e-9, rtol=0)
    assert abs(ekf5.x[3] - x[3]) > 0  # the correlated calibration states moved


def test_robot_block_shape_errors():
    with pytest.raises(ConfigError, match="robot_cov"):
        EKF(np.zeros(5), np.eye(3))
    ekf = EKF(np.zeros(5), np.eye(5))
    with pytest.raises(ValueError, match="robot block has 5"):
        ekf.predict(UnicycleModel(), [0.1, 0.0], 0.1)


def test_deferred_updates_match_dense_textbook_through_every_operation(monkeypatch):
    """Large-state layout with deferred updates (forced at small n): predictions, scalar and 2-D
    updates, gate rejections, block and column reads, landmark insertion and removal, interleaved at
    random while updates are pending, against the dense reference; and the same filter folding
    every update at once (``deferred_rank=1``) gives the same numbers."""
    monkeypatch.setattr(ekf_module, "DENSE_MAX_N", 0)
    rng = np.random.default_rng(11)
    ekf, x, P = _random_ekf(rng, 12)
    eager = EKF(x[:3], P[:3, :3], deferred_rank=1)
    for i in range(12):
        s = 3 + 2 * i
        eager.add_landmark(100 + i, x[s : s + 2], P[s : s + 2, s : s + 2], cross_cov=P[s : s + 2, :s])
    reference = _DenseReference(ekf)
    ids = list(range(100, 112))
    bearing = BearingModel(sigma_rad=0.02)
    range_bearing = RangeBearingModel(sigma_range_m=0.05, sigma_bearing_rad=0.02)
    motion = UnicycleModel(sigma_v_mps=0.02, sigma_omega_radps=0.02)
    saw_pending = 0
    for step in range(1500):
        op = rng.random()
        if op < 0.3:
            u = rng.normal([0.2, 0.0], [0.05, 0.3])
            for f in (ekf, eager):
                f.predict(motion, u, 0.1)
            reference.predict(motion, u, 0.1)
        elif op < 0.85:
            lid = ids[int(rng.integers(len(ids)))]
            start = ekf.landmark_slot(lid)[0]
            model = bearing if rng.random() < 0.6 else range_bearing
            z = model.predict(reference.x[:3], reference.x[start : start + 2])
            z = z + rng.normal(scale=0.02, size=model.dim)
            if rng.random() < 0.05:
                z = z + 1.0  # an outlier the gate must reject, leaving the state as it was
            results = [f.update(z, model, landmark_id=lid, gate_probability=0.999) for f in (ekf, eager)]
            assert results[0].accepted == results[1].accepted
            assert results[0].nis == pytest.approx(results[1].nis, rel=1e-9)
            if results[0].accepted:
                reference.update(z, model, start)
        elif op < 0.93:
            lid = ids[int(rng.integers(len(ids)))]
            start = ekf.landmark_slot(lid)[0]
            np.testing.assert_allclose(
                ekf.landmark_cov(lid),
                reference.P[start : start + 2, start : start + 2],
                rtol=1e-7,
                atol=1e-12,
            )
            np.testing.assert_allclose(ekf.robot_cov, reference.P[:3, :3], rtol=1e-7, atol=1e-12)
            np.testing.assert_allclose(ekf.robot_cross_cov(), reference.P[:3], rtol=1e-7, atol=1e-12)
            idx = np.r_[start : start + 2, 0:3]
            np.testing.assert_allclose(
                ekf.marginal_cov(idx), reference.P[np.ix_(idx, idx)], rtol=1e-7, atol=1e-12
            )
        elif op < 0.97 and len(ids) > 4:
            lid = ids.pop(int(rng.integers(len(ids))))
            start = ekf.landmark_slot(lid)[0]
            keep = np.r_[0:start, start + 2 : reference.x.size]
            reference.x, reference.P = reference.x[keep], reference.P[np.ix_(keep, keep)]
            for f in (ekf, eager):
                f.remove_landmark(lid)
        else:
            lid = 200 + step
            mean = rng.uniform(-5, 5, 2)
            cross = 0.5 * ekf.robot_cross_cov()[:2]  # as if l = 0.5 (x, y) + noise: P stays PD
            cov = 0.25 * ekf.robot_cov[:2, :2] + 0.05 * np.eye(2)
            for f in (ekf, eager):
                f.add_landmark(lid, mean, cov, cross_cov=cross)
            ids.append(lid)
            n = reference.x.size
            reference.x = np.concatenate([reference.x, mean])
            P_new = np.zeros((n + 2, n + 2))
            P_new[:n, :n], P_new[n:, n:], P_new[n:, :n], P_new[:n, n:] = reference.P, cov, cross, cross.T
            reference.P = P_new
        saw_pending = max(saw_pending, ekf._pending)
    assert saw_pending > 8  # the deferred path was exercised, several updates held at once
    np.testing.assert_allclose(ekf.x, reference.x, rtol=1e-8, atol=1e-9)
    np.testing.assert_allclose(ekf.P, reference.P, rtol=1e-6, atol=1e-11)
    np.testing.assert_allclose(ekf.P, eager.P, rtol=1e-9, atol=1e-13)
    np.testing.assert_allclose(ekf.x, eager.x, rtol=1e-11, atol=1e-12)
