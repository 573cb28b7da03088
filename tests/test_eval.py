"""visnav.eval: TUM I/O, metrics against evo (dev-only, GPL: imported in tests only), plots, report."""

from __future__ import annotations

import html
from pathlib import Path

import numpy as np
import pytest
from evo.core import metrics as evo_metrics
from evo.core import sync as evo_sync
from evo.core.trajectory import PoseTrajectory3D
from evo.core.units import Unit

from visnav.errors import ConfigError, DataFormatError, DataNotFoundError
from visnav.eval import (
    Report,
    Section,
    align_se2,
    associate,
    ate,
    covariance_ellipse,
    ellipse_scale,
    plot_errors_over_time,
    plot_trajectories,
    read_tum,
    rpe,
    rpe_pairs,
    write_tum,
)
from visnav.geometry import angle_diff, compose, inverse
from visnav.trajectory import Trajectory

EVO_TOL = 1e-6
PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


# ----------------------------------------------------------------------------- helpers
def random_walk(rng: np.random.Generator, n: int = 400, dt: float = 0.1) -> Trajectory:
    """A smooth random planar path: speed 0.2..1.5 m/s, turning noise."""
    theta = np.cumsum(rng.normal(0.0, 0.15, n)) + rng.uniform(-np.pi, np.pi)
    step = rng.uniform(0.02, 0.15, n)
    xy = np.cumsum(np.column_stack([step * np.cos(theta), step * np.sin(theta)]), axis=0)
    t = 1000.0 + dt * np.arange(n) + rng.uniform(-0.2, 0.2) * dt
    return Trajectory(t, np.column_stack([xy, theta]))


def noisy_estimate(rng: np.random.Generator, ref: Trajectory, offset: np.ndarray,
                   sigma_xy: float = 0.05, sigma_th: float = 0.02) -> Trajectory:
    """``offset (+) ref`` with drift (random-walk heading error) and white noise."""
    n = len(ref)
    drift = np.cumsum(rng.normal(0.0, 0.002, n))
    poses = ref.poses.copy()
    poses[:, 2] += drift + rng.normal(0.0, sigma_th, n)
    poses[:, :2] += rng.normal(0.0, sigma_xy, (n, 2)) + np.cumsum(rng.normal(0.0, 0.003, (n, 2)), axis=0)
    return Trajectory(ref.t_s, compose(offset, poses))


def to_evo(traj: Trajectory) -> PoseTrajectory3D:
    xyz = np.column_stack([traj.xy, np.zeros(len(traj))])
    half = 0.5 * traj.poses[:, 2]
    wxyz = np.column_stack([np.cos(half), np.zeros(len(traj)), np.zeros(len(traj)), np.sin(half)])
    return PoseTrajectory3D(positions_xyz=xyz, orientations_quat_wxyz=wxyz, timestamps=traj.t_s.copy())


def evo_stats(metric) -> dict[str, float]:
    return metric.get_all_statistics()


def assert_stats_match(ours, theirs: dict[str, float]) -> float:
    """Compare our flat *_m statistics with evo's dict; return the largest deviation."""
    pairs = {"rmse": ours.rmse_m, "mean": ours.mean_m, "median": ours.median_m, "std": ours.std_m,
             "min": ours.min_m, "max": ours.max_m, "sse": ours.sse}
    dev = max(abs(pairs[k] - theirs[k]) for k in pairs)
    assert dev < EVO_TOL, (pairs, theirs)
    return dev


OFFSETS = {
    "identity": np.array([0.0, 0.0, 0.0]),
    "small": np.array([0.3, -0.2, 0.1]),
    "big": np.array([57.0, -31.0, 2.7]),
}


@pytest.fixture(params=list(OFFSETS), scope="module")
def ref_est(request) -> tuple[Trajectory, Trajectory]:
    seed = {"identity": 1, "small": 2, "big": 3}[request.param]
    rng = np.random.default_rng(seed)
    ref = random_walk(rng)
    return ref, noisy_estimate(rng, ref, OFFSETS[request.param])


# ----------------------------------------------------------------------------- TUM
def test_tum_round_trip(tmp_path: Path, rng: np.random.Generator) -> None:
    traj = random_walk(rng, n=50)
    poses = traj.poses.copy()
    poses[::7, 2] = -np.pi  # the wrap boundary survives
    traj = Trajectory(traj.t_s, poses)
    path = write_tum(tmp_path / "sub" / "traj.txt", traj)
    lines = path.read_text().splitlines()
    assert lines[0].startswith("#") and len(lines) == 51
    assert all(len(line.split()) == 8 for line in lines[1:])
    back = read_tum(path)
    np.testing.assert_allclose(back.t_s, traj.t_s, rtol=0, atol=1e-9)
    np.testing.assert_allclose(back.xy, traj.xy, rtol=0, atol=1e-9)
    assert np.max(np.abs(angle_diff(back.poses[:, 2], traj.poses[:, 2]))) < 1e-9
    assert np.all(back.poses[:, 2] >= -np.pi) and np.all(back.poses[:, 2] < np.pi)


def test_tum_reads_comments_blank_lines_and_3d_quaternions(tmp_path: Path) -> None:
    yaw = 0.7
    # A quaternion for yaw 0.7 after a tiny roll, slightly off unit norm (6 decimals).
    qz, qw = np.sin(yaw / 2), np.cos(yaw / 2)
    text = (
        "# a comment\n\n"
        f"1.0 1 2 0.5 0 0 {qz:.6f} {qw:.6f}\n"
        "   \n# another\n"
        "2.0\t3\t4\t0\t0\t0\t0\t1\n"
    )
    p = tmp_path / "t.txt"
    p.write_text(text)
    traj = read_tum(p)
    np.testing.assert_allclose(traj.t_s, [1.0, 2.0])
    np.testing.assert_allclose(traj.poses, [[1, 2, yaw], [3, 4, 0]], atol=1e-6)


GOOD = "1.0 0 0 0 0 0 0 1\n"
MALFORMED = {
    "too_few_columns": ("# header\n" + GOOD + "2.0 0 0 0 0 0 1\n", 3, "columns"),
    "too_many_columns": (GOOD + "2.0 0 0 0 0 0 0 1 9\n", 2, "columns"),
    "non_numeric": (GOOD + "\n2.0 0 abc 0 0 0 0 1\n", 3, "non-numeric"),
    "nan": (GOOD + "2.0 0 nan 0 0 0 0 1\n", 2, "not finite"),
    "inf_time": (GOOD + "inf 0 0 0 0 0 0 1\n", 2, "not finite"),
    "equal_time": (GOOD + "1.0 0 0 0 0 0 0 1\n", 2, "time stamp"),
    "decreasing_time": (GOOD + "2.0 0 0 0 0 0 0 1\n# c\n1.5 0 0 0 0 0 0 1\n", 4, "time stamp"),
    "non_unit_quaternion": (GOOD + "2.0 0 0 0 0 0 0.5 1\n", 2, "quaternion"),
    "zero_quaternion": ("1.0 0 0 0 0 0 0 0\n", 1, "quaternion"),
}


@pytest.mark.parametrize("case", list(MALFORMED))
def test_tum_malformed_names_line(tmp_path: Path, case: str) -> None:
    text, line, words = MALFORMED[case]
    p = tmp_path / f"{case}.txt"
    p.write_text(text)
    with pytest.raises(DataFormatError, match=words) as info:
        read_tum(p)
    assert info.value.line == line
    assert f"{p}:{line}:" in str(info.value)


@pytest.mark.parametrize("text", ["", "# only a header\n\n"])
def test_tum_empty_file(tmp_path: Path, text: str) -> None:
    p = tmp_path / "empty.txt"
    p.write_text(text)
    with pytest.raises(DataFormatError, match="no poses"):
        read_tum(p)


def test_tum_missing_file(tmp_path: Path) -> None:
    with pytest.raises(DataNotFoundError, match="not found"):
        read_tum(tmp_path / "nope.txt")


# ----------------------------------------------------------------------------- association
def test_associate_matches_evo(rng: np.random.Generator) -> None:
    ref = random_walk(rng, n=300, dt=0.05)
    # The estimate: every second pose, jittered stamps, some dropped, extending past the end.
    keep = np.sort(rng.choice(np.arange(0, 300, 2), 120, replace=False))
    t_est = ref.t_s[keep] + rng.uniform(-0.015, 0.015, keep.size)
    est = Trajectory(t_est, ref.poses[keep])
    for max_diff in (0.005, 0.01, 0.02):
        a, b = associate(ref, est, max_diff_s=max_diff)
        ea, eb = evo_sync.associate_trajectories(to_evo(ref), to_evo(est), max_diff=max_diff)
        np.testing.assert_array_equal(a.t_s, ea.timestamps)
        np.testing.assert_array_equal(b.t_s, eb.timestamps)
        # Swapped roles: the shorter one is the reference now.
        b2, a2 = associate(est, ref, max_diff_s=max_diff)
        eb2, ea2 = evo_sync.associate_trajectories(to_evo(est), to_evo(ref), max_diff=max_diff)
        np.testing.assert_array_equal(b2.t_s, eb2.timestamps)
        np.testing.assert_array_equal(a2.t_s, ea2.timestamps)
    # With a time offset.
    a, b = associate(ref, est, max_diff_s=0.01, offset_s=0.05)
    ea, eb = evo_sync.associate_trajectories(to_evo(ref), to_evo(est), max_diff=0.01, offset_2=0.05)
    np.testing.assert_array_equal(a.t_s, ea.timestamps)
    np.testing.assert_array_equal(b.t_s, eb.timestamps)


def test_associate_errors() -> None:
    a = Trajectory([0.0, 1.0, 2.0], np.zeros((3, 3)))
    b = Trajectory([10.0, 11.0], np.zeros((2, 3)))
    with pytest.raises(ConfigError, match="max_diff_s"):
        associate(a, b)
    dense = Trajectory([0.0, 0.004, 1.0], np.zeros((3, 3)))
    sparse = Trajectory([0.002, 2.0, 3.0, 4.0], np.zeros((4, 3)))
    with pytest.raises(ConfigError, match="same pose"):
        associate(sparse, dense)


# ----------------------------------------------------------------------------- ATE
@pytest.mark.parametrize("align", [True, False])
def test_ate_matches_evo(ref_est, align: bool) -> None:
    ref, est = ref_est
    ours = ate(ref, est, align=align)
    evo_ref, evo_est = to_evo(ref), to_evo(est)
    if align:
        r, t, s = evo_est.align(evo_ref)
        assert s == 1.0
        c, s_ = np.cos(ours.T_ref_est[2]), np.sin(ours.T_ref_est[2])
        np.testing.assert_allclose(r[:2, :2], [[c, -s_], [s_, c]], atol=EVO_TOL)
        np.testing.assert_allclose(r[2, 2], 1.0, atol=EVO_TOL)
        np.testing.assert_allclose(t[:2], ours.T_ref_est[:2], atol=EVO_TOL)
    else:
        np.testing.assert_array_equal(ours.T_ref_est, np.zeros(3))
    ape = evo_metrics.APE(evo_metrics.PoseRelation.translation_part)
    ape.process_data((evo_ref, evo_est))
    dev = assert_stats_match(ours, evo_stats(ape))
    dev = max(dev, float(np.max(np.abs(ours.errors_m - ape.error))))
    assert dev < EVO_TOL
    assert ours.n == len(ref) and ours.aligned is align


def test_alignment_recovers_known_transform(rng: np.random.Generator) -> None:
    ref = random_walk(rng, n=100)
    T_est_ref = np.array([-12.5, 40.25, -2.9])  # the estimate frame seen from the reference frame, inverted
    est = Trajectory(ref.t_s, compose(T_est_ref, ref.poses))
    result = ate(ref, est, align=True)
    # T_ref_est must undo T_est_ref exactly.
    np.testing.assert_allclose(compose(result.T_ref_est, T_est_ref), np.zeros(3), atol=1e-9)
    assert result.rmse_m < 1e-9 and result.max_m < 1e-9
    # A straight line (rank-1 covariance) still fixes the transform.
    x = np.arange(10.0)
    line = Trajectory(x, np.column_stack([x, np.zeros(10), np.zeros(10)]))
    T = np.array([1.0, 2.0, 0.5])
    moved = Trajectory(line.t_s, compose(T, line.poses))
    np.testing.assert_allclose(align_se2(moved.xy, line.xy), inverse(T), atol=1e-9)


def test_ate_needs_associated_trajectories(rng: np.random.Generator) -> None:
    ref = random_walk(rng, n=20)
    with pytest.raises(ValueError, match="associate"):
        ate(ref, Trajectory(ref.t_s[:10], ref.poses[:10]))


# ----------------------------------------------------------------------------- RPE
RPE_CASES = [
    (1, "frames", False),
    (1, "frames", True),
    (10, "frames", False),
    (10, "frames", True),
    (1.0, "meters", False),
    (1.0, "meters", True),
    (3.5, "meters", False),
    (3.5, "meters", True),
]


@pytest.mark.parametrize(("delta", "unit", "all_pairs"), RPE_CASES)
def test_rpe_matches_evo(ref_est, delta, unit: str, all_pairs: bool) -> None:
    ref, est = ref_est
    evo_unit = Unit.frames if unit == "frames" else Unit.meters
    ours = rpe(ref, est, delta=delta, delta_unit=unit, all_pairs=all_pairs)
    evo_ref, evo_est = to_evo(ref), to_evo(est)
    m = evo_metrics.RPE(evo_metrics.PoseRelation.translation_part, delta=delta, delta_unit=evo_unit,
                        all_pairs=all_pairs)
    m.process_data((evo_ref, evo_est))
    np.testing.assert_array_equal(ours.pairs[:, 1], m.delta_ids)
    dev = assert_stats_match(ours, evo_stats(m))
    dev = max(dev, float(np.max(np.abs(ours.errors_m - m.error))))
    m_rot = evo_metrics.RPE(evo_metrics.PoseRelation.rotation_angle_deg, delta=delta, delta_unit=evo_unit,
                            all_pairs=all_pairs)
    m_rot.process_data((evo_ref, evo_est))
    dev_rot = float(np.max(np.abs(ours.rot_errors_deg - m_rot.error)))
    assert abs(ours.rotation_deg.rmse - m_rot.get_statistic(evo_metrics.StatisticsType.rmse)) < EVO_TOL
    assert dev < EVO_TOL and dev_rot < EVO_TOL


def test_rpe_pairs_match_evo_filters_on_stationary_and_exact_steps() -> None:
    from evo.core import filters

    # Exactly representable steps (0.25 m) land on delta exactly; a stationary stretch repeats lengths.
    x = np.concatenate([np.arange(0, 3, 0.25), np.full(5, 3.0), 3.0 + np.arange(1, 12) * 0.25])
    zeros = np.zeros_like(x)
    traj = Trajectory(np.arange(x.size, dtype=float), np.column_stack([x, zeros, zeros]))
    se3 = to_evo(traj).poses_se3
    for delta in (0.5, 1.0, 1.3):
        for all_pairs in (False, True):
            ours = rpe_pairs(traj, delta, "meters", all_pairs=all_pairs)
            theirs = filters.filter_pairs_by_path(se3, delta, delta * 0.1, all_pairs)
            np.testing.assert_array_equal(ours, np.array(theirs).reshape(-1, 2))


def test_rpe_pairs_from_reference_and_errors(ref_est) -> None:
    ref, est = ref_est
    r = rpe(ref, est, delta=2.0, delta_unit="meters", pairs_from_reference=True)
    m = evo_metrics.RPE(evo_metrics.PoseRelation.translation_part, delta=2.0, delta_unit=Unit.meters,
                        pairs_from_reference=True)
    m.process_data((to_evo(ref), to_evo(est)))
    np.testing.assert_allclose(r.errors_m, m.error, atol=EVO_TOL)
    with pytest.raises(ConfigError, match="delta"):
        rpe(ref, est, delta=1.5, delta_unit="frames")
    with pytest.raises(ConfigError, match="delta"):
        rpe(ref, est, delta=-1.0, delta_unit="meters")
    with pytest.raises(ConfigError, match="no pose pair"):
        rpe(ref, est, delta=len(ref), delta_unit="frames")
    with pytest.raises(ConfigError, match="delta_unit"):
        rpe(ref, est, delta_unit="seconds")  # type: ignore[arg-type]


def test_rpe_is_zero_for_rigidly_moved_estimate(rng: np.random.Generator) -> None:
    ref = random_walk(rng, n=80)
    est = Trajectory(ref.t_s, compose(np.array([5.0, -3.0, 1.0]), ref.poses))
    r = rpe(ref, est, delta=3)
    assert r.max_m < 1e-9 and r.rotation_deg.max < 1e-7


# ----------------------------------------------------------------------------- plots
def test_covariance_ellipse_axes_diagonal() -> None:
    sx, sy = 2.0, 0.5
    mean = np.array([1.0, -2.0])
    cov = np.diag([sx**2, sy**2])
    e = covariance_ellipse(mean, cov, n_sigma=1.0, num_points=360)
    assert e.shape == (361, 2)
    np.testing.assert_allclose(e[0], e[-1])
    d = e - mean
    np.testing.assert_allclose(np.abs(d[:, 0]).max(), sx, rtol=1e-6)
    np.testing.assert_allclose(np.abs(d[:, 1]).max(), sy, rtol=1e-4)
    # Every point satisfies the ellipse equation.
    np.testing.assert_allclose((d[:, 0] / sx) ** 2 + (d[:, 1] / sy) ** 2, 1.0, atol=1e-12)
    k95 = ellipse_scale(probability=0.95)
    np.testing.assert_allclose(k95, np.sqrt(-2 * np.log(0.05)), rtol=1e-12)  # chi2(2) closed form
    e95 = covariance_ellipse(mean, cov, probability=0.95, num_points=360)
    np.testing.assert_allclose(np.abs(e95 - mean).max(axis=0), [k95 * sx, k95 * sy], rtol=1e-4)
    with pytest.raises(ValueError, match="positive semi-definite"):
        covariance_ellipse(mean, np.diag([1.0, -1.0]))


def test_plots_write_png(tmp_path: Path, rng: np.random.Generator) -> None:
    ref = random_walk(rng, n=60)
    est = noisy_estimate(rng, ref, OFFSETS["small"])
    lm = rng.uniform(-3, 3, (4, 2))
    covs = np.stack([np.diag(rng.uniform(0.01, 0.1, 2)) for _ in range(4)])
    p = plot_trajectories(
        tmp_path / "traj.png", {"truth": ref, "estimate": est}, "A & B <test>",
        segments=np.array([[-5, -5, 5, -5], [5, -5, 5, 5]]), landmarks=lm, landmark_covariances=covs,
        landmarks_true=lm + 0.05, points={"features": rng.uniform(-3, 3, (10, 2))},
    )
    data = p.read_bytes()
    assert data.startswith(PNG_MAGIC) and len(data) > 1000
    r = ate(ref, est)
    q = rpe(ref, est, delta=5)
    p2 = plot_errors_over_time(tmp_path / "err.png", r.t_s, {"ATE": r.errors_m, "RPE": (q.t_s, q.errors_m)})
    data2 = p2.read_bytes()
    assert data2.startswith(PNG_MAGIC) and len(data2) > 1000
    assert not list(tmp_path.glob(".*.tmp"))


# ----------------------------------------------------------------------------- report
def test_report_writes_escaped_html(tmp_path: Path) -> None:
    report = Report("Run <1> & co")
    report.add_section("Localisation", "EKF <b>on</b> the \"rough\" map")
    report.add_metrics({"ate_rmse_m": 0.123456789, "n": 42, "rotation_deg": {"rmse": 1.5}})
    report.add_image("figs/traj.png", caption="Trajectories <top view>")
    section = Section("SLAM").add_table(["name", "value"], [["a<b", 1.0], ["c", 2]])
    report.add(section)
    report.add_section("Late capability").add_text("added later")
    path = report.write(tmp_path / "report" / "index.html")
    text = path.read_text(encoding="utf-8")
    assert text.startswith("<!DOCTYPE html>") and "<style>" in text
    assert html.escape("Run <1> & co") in text and "<b>on</b>" not in text
    assert html.escape('EKF <b>on</b> the "rough" map') in text
    assert '<img src="figs/traj.png"' in text and html.escape("Trajectories <top view>") in text
    assert "0.123457" in text and "rotation_deg.rmse" in text and "a&lt;b" in text
    order = [text.index(s) for s in ("Localisation", "SLAM", "Late capability")]
    assert order == sorted(order)
    # The state survives a round trip and more sections can be appended later.
    again = Report.from_dict(report.to_dict()).add_section("Attention", "third run")
    assert again.to_html().count("<section>") == 5  # the summary (it found ate_rmse_m) and 4 sections
    with pytest.raises(ValueError, match="relative"):
        report.add_image(tmp_path / "abs.png")


def test_report_opens_with_a_summary_that_flags_values_outside_their_band() -> None:
    report = Report("run")
    report.add_section("SLAM").add_metrics(
        {"ate_rmse_m": 0.1, "ate_rmse_odometry_m": 2.3, "nees_mean": 0.4, "nees_band": [2.36, 3.72]}
    )
    report.add_image("slam.png")
    report.add_table(["k", "v"], [[str(i), i] for i in range(40)], caption="per step")
    report.add_section("Buttons").add_headline("precision", 0.8, baseline=0.9, lower_is_better=False)
    rows = {(r[0], r[1]): r for r in report.summary_rows()}
    assert rows[("SLAM", "ATE RMSE [m]")][2:] == ["0.1", "2.3", "", ""]
    assert rows[("SLAM", "NEES, time average")][5] == "below its band [2.36, 3.72]"
    assert rows[("Buttons", "precision")][5] == "worse than its baseline"
    text = report.to_html()
    assert text.index("<h2>Summary</h2>") < text.index("<h2>SLAM</h2>")
    assert text.index('<img src="slam.png"') < text.index("<table>", text.index("<h2>SLAM</h2>"))
    assert "<details><summary>per step (40 rows)</summary>" in text  # the long table is folded
    assert text.count("<details>") == 1  # the 4-row metrics table is not
