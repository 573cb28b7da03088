"""``visnav localize``: rough-map localisation from stereo pixels (paper 000-1), end to end.

* :func:`table1_scenario`: the paper's Table 1: one stereo view, prior std (10 m, 10 m, 10 deg), then
  walls, vanishing point 1, vanishing point 2 and the corner(s) integrated in turn.
* :func:`route_scenario`: a lap of the campus with odometry prediction and visual updates every few
  metres; the estimate against ground truth and against dead reckoning.
* :func:`run_campus` writes a run folder; :func:`run_user_data` runs on a user's own recording:

  ``DIR/left/<t>.png`` and ``DIR/right/<t>.png`` (rectified pairs, ``<t>`` the time stamp in seconds,
  e.g. ``12.500.png``), ``DIR/calibration.yaml`` with ``focal_px``, ``cx_px``, ``cy_px``,
  ``baseline_m`` and optionally ``camera_height_m``; odometry as a TUM trajectory (``.tum``/``.txt``,
  poses, turned into (v, omega) between stamps) or a CSV with header ``t_s,v_mps,omega_radps``;
  the map's ``start`` feature gives the prior.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from visnav.errors import ConfigError, DataFormatError, DataNotFoundError
from visnav.estimation.consistency import chi2_band, consistency_test
from visnav.estimation.motion import integrate_odometry
from visnav.eval import Report
from visnav.eval.metrics import ate
from visnav.eval.plots import covariance_ellipse, save_figure
from visnav.geometry import wrap_angle
from visnav.io import atomic_write_text, save_json
from visnav.localization.frontend import StereoFrontEnd
from visnav.localization.localizer import PoseRecord, RoughMapLocalizer
from visnav.localization.motion import SlipOdometryModel
from visnav.maps.rough_map import RoughMap, load_example_map
from visnav.pipelines.odometry import StageCallback, ignore_stage
from visnav.sensors import OdometryLog
from visnav.sim.campus import (
    CampusRig,
    CampusWorld,
    campus_encoder_errors,
    campus_waypoints,
    render_stereo,
    simulate_route,
)
from visnav.sim.odometry import EncoderErrorModel
from visnav.sim.robot import DiffDriveParams
from visnav.trajectory import Trajectory
from visnav.vision.stereo import StereoCamera

FloatArray = NDArray[np.float64]

PAPER_PRIOR_STD = (10.0, 10.0, 10.0)  # m, m, deg (Table 1, first row)
PAPER_FINAL_STD = (6.2, 3.6, 3.0)  # m, m, deg (Table 1, last row)
TABLE1_POSE = (-2.0, -14.0, 140.0)  # a view of building B1's corner with sky at its right (deg)
TABLE1_LABELS = ("initial", "walls", "vanishing point 1", "vanishing point 2", "corner")
CHI2_95_2DOF = 5.991464547107979


def _prior_cov(std_m_m_deg: tuple[float, float, float]) -> FloatArray:
    return np.diag([std_m_m_deg[0] ** 2, std_m_m_deg[1] ** 2, np.deg2rad(std_m_m_deg[2]) ** 2])


def _frontend(rig: CampusRig) -> StereoFrontEnd:
    return StereoFrontEnd(rig.camera, camera_height_m=rig.camera_height_m)


# ----------------------------------------------------------------------------- Table 1
@dataclass(frozen=True)
class Table1Result:
    true_pose: FloatArray
    records: list[PoseRecord]
    counts: dict[str, tuple[int, int]]  # kind -> (matched, observed)
    inside_95: bool
    images: tuple[NDArray[np.uint8], NDArray[np.uint8]]

    def rows(self) -> list[dict[str, float | str]]:
        out: list[dict[str, float | str]] = []
        for r in self.records:
            s = r.std
            out.append(
                {
                    "feature": r.label,
                    "x_m": float(r.mean[0]),
                    "x_std_m": float(s[0]),
                    "y_m": float(r.mean[1]),
                    "y_std_m": float(s[1]),
                    "theta_deg": float(np.rad2deg(r.mean[2])),
                    "theta_std_deg": float(np.rad2deg(s[2])),
                }
            )
        return out


def table1_scenario(
    rng: np.random.Generator,
    *,
    rough: RoughMap | None = None,
    rig: CampusRig | None = None,
    true_pose_deg: tuple[float, float, float] = TABLE1_POSE,
    jitter: bool = False,
    prior_mean: FloatArray | None = None,
    association: str = "jcbb",
) -> Table1Result:
    """Render the Table-1 view of a rough campus and integrate the feature types in the paper's order.

    The true world is the map with per-building offsets drawn from its uncertainty; the prior mean is
    drawn from ``N(true, diag(10 m, 10 m, 10 deg)^2)`` unless given. ``jitter`` moves the true pose by
    ``N(0, 1 m)`` and ``N(0, 3 deg)`` (for Monte Carlo over views).

    ``association="jcbb"`` (default) associates all walls and corners of the view jointly
    (:meth:`RoughMapLocalizer.associate`: joint compatibility, iterated EKF, geometric veto) and then
    fuses walls, VP1, VP2 and the corners in the paper's order by the iterated EKF; ``"nn"`` is the
    paper's nearest-neighbour matching of one feature type at a time with plain EKF updates.
    """
    if association not in ("jcbb", "nn"):
        raise ConfigError(f"association ({association!r}) must be 'jcbb' or 'nn'")
    rough = load_example_map() if rough is None else rough
    rig = CampusRig() if rig is None else rig
    world = CampusWorld.from_rough_map(rough, rng)
    true = np.array([true_pose_deg[0], true_pose_deg[1], np.deg2rad(true_pose_deg[2])])
    if jitter:
        true = true + np.array([rng.normal(0, 1.0), rng.normal(0, 1.0), np.deg2rad(rng.normal(0, 3.0))])
    left, right, _ = render_stereo(world, true, rig, rng)
    feats = _frontend(rig).process(left, right, rng)
    P0 = _prior_cov(PAPER_PRIOR_STD)
    mean0 = rng.multivariate_normal(true, P0) if prior_mean is None else np.asarray(prior_mean, dtype=float)
    loc = RoughMapLocalizer(rough, rig.camera)
    loc.start(mean0, P0, TABLE1_LABELS[0])
    vps = sorted(feats.vanishing_points, key=lambda v: -(v.segment.u1 - v.segment.u0))[:2]
    counts = loc.fuse_in_rows(feats.walls, vps, feats.corners, TABLE1_LABELS[1:], joint=association == "jcbb")
    e = loc.pose[:2] - true[:2]
    inside = bool(e @ np.linalg.solve(loc.pose_cov[:2, :2], e) <= CHI2_95_2DOF)
    return Table1Result(true, list(loc.history), counts, inside, (left, right))


def table1_text(result: Table1Result) -> str:
    """Table 1 of the paper, as text: estimate (std) per feature row."""
    lines = [f"{'feature':<20} {'x (m) (std)':>16} {'y (m) (std)':>16} {'theta (deg) (std)':>20}"]
    for r in result.rows():
        lines.append(
            f"{r['feature']:<20} {r['x_m']:>8.1f} ({r['x_std_m']:4.1f}) "
            f"{r['y_m']:>8.1f} ({r['y_std_m']:4.1f})"
            f" {r['theta_deg']:>11.1f} ({r['theta_std_deg']:4.1f})"
        )
    t = result.true_pose
    lines.append(f"{'true pose':<20} {t[0]:>8.1f}        {t[1]:>8.1f}        {np.rad2deg(t[2]):>11.1f}")
    return "\n".join(lines)


def plot_table1(path: Path, rough: RoughMap, result: Table1Result) -> Path:
    """Paper Fig. 3: the 95% ellipses of the pose after each feature type on the map."""
    from matplotlib.figure import Figure

    fig = Figure(figsize=(7, 6))
    ax = fig.add_subplot()
    for b in rough.buildings:
        p = np.vstack([b.polygon_xy, b.polygon_xy[:1]])
        ax.plot(p[:, 0], p[:, 1], color="0.3", lw=1.2)
        cx, cy = b.centroid_xy
        ax.text(cx, cy, b.building_id, ha="center", va="center", fontsize=7, color="0.4", clip_on=True)
    colours = ["black", "red", "magenta", "blue", "green"]
    for rec, col in zip(result.records, colours, strict=False):
        ell = covariance_ellipse(rec.mean[:2], rec.cov[:2, :2])
        ax.plot(ell[:, 0], ell[:, 1], color=col, lw=1.2, label=f"{rec.label}")
        ax.plot(*rec.mean[:2], marker="+", color=col)
    t = result.true_pose
    ax.plot(t[0], t[1], marker="*", color="gold", markeredgecolor="k", markersize=12, label="true pose")
    ax.arrow(t[0], t[1], 3 * np.cos(t[2]), 3 * np.sin(t[2]), head_width=0.8, color="k")
    ax.set_aspect("equal", adjustable="box")  # fixed limits: the box adapts, not the data range
    ax.set_xlim(t[0] - 35, t[0] + 25)
    ax.set_ylim(t[1] - 25, t[1] + 30)
    ax.grid(True, alpha=0.4)
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_title("Localisation with 95% uncertainty ellipses (cf. paper Fig. 3)")
    ax.legend(loc="best", fontsize="small")
    return save_figure(path, fig)


# ----------------------------------------------------------------------------- route
@dataclass(frozen=True)
class RouteResult:
    ground_truth: Trajectory
    estimate: Trajectory
    dead_reckoning: Trajectory
    frame_times_s: FloatArray
    frame_covs: FloatArray  # (F, 3, 3) robot covariance after each frame's update
    frame_nees: FloatArray  # (F,)
    matched: dict[str, int]
    observed: dict[str, int]
    ate_rmse_m: float
    ate_rmse_odometry_m: float
    nis: dict[str, FloatArray] = field(default_factory=dict)  # kind -> NIS of every fused observation

    def nis_summary(self) -> dict[str, Any]:
        """Mean NIS per feature type with its 95% chi-square bands (:func:`nis_summary`)."""
        return nis_summary(self.nis)


NIS_DOF = {"wall": 2, "vanishing_point": 1, "corner": 2}


def gated_nis_band(
    dof: int, n: int, gate_probability: float = 0.99, probability: float = 0.95
) -> tuple[float, float]:
    """95% band of the mean of ``n`` chi-square(``dof``) values each truncated at the association gate
    ``q = chi2.ppf(gate_probability, dof)`` (normal approximation; moments of the truncated chi-square:
    ``E[X; X<q] = k F_{k+2}(q)``, ``E[X^2; X<q] = k (k+2) F_{k+4}(q)``). Vanishing points are gated one by
    one, so this is their band; walls and corners are gated jointly (JCBB), which truncates each value
    less, so their expected mean lies between this band's centre and ``dof``."""
    from scipy.stats import chi2, norm

    q = chi2.ppf(gate_probability, dof)
    m1 = dof * chi2.cdf(q, dof + 2) / gate_probability
    m2 = dof * (dof + 2) * chi2.cdf(q, dof + 4) / gate_probability
    half = float(norm.ppf(0.5 + probability / 2) * np.sqrt(max(m2 - m1 * m1, 0.0) / max(n, 1)))
    return float(m1 - half), float(m1 + half)


def nis_summary(nis: dict[str, FloatArray]) -> dict[str, Any]:
    """Per feature type: ``nis_count_<kind>``, ``nis_mean_<kind>``, ``nis_band_<kind>`` (the two-sided
    95% band of the mean of that many independent chi-square values of the kind's dof) and
    ``nis_band_gated_<kind>`` (the same for values truncated at the 99% association gate,
    :func:`gated_nis_band`): a mean above the band means a noise covariance too small (or a bias, or
    wrong pairings), below it one too large."""
    out: dict[str, Any] = {}
    for kind, dof in NIS_DOF.items():
        v = np.asarray(nis.get(kind, []), dtype=float)
        out[f"nis_count_{kind}"] = int(v.size)
        if v.size:
            out[f"nis_mean_{kind}"] = float(v.mean())
            out[f"nis_band_{kind}"] = list(chi2_band(dof, int(v.size)))
            out[f"nis_band_gated_{kind}"] = list(gated_nis_band(dof, int(v.size)))
    return out


def odometry_model(
    errors: EncoderErrorModel | None = None,
    robot: DiffDriveParams | None = None,
    ticks_per_rev: int | None = None,
) -> SlipOdometryModel:
    """The localiser's Q from the encoder error model's documented random-slip parameters
    (default: :func:`visnav.sim.campus.campus_encoder_errors`, the campus robot's)."""
    errors = campus_encoder_errors() if errors is None else errors
    robot = DiffDriveParams() if robot is None else robot
    ticks = errors.ticks_per_rev if ticks_per_rev is None else ticks_per_rev
    return SlipOdometryModel(
        distance_std_m_per_sqrt_m=errors.distance_noise_std_m_per_sqrt_m,
        yaw_std_rad_per_sqrt_m=errors.yaw_noise_std_rad_per_sqrt_m,
        quantisation_m=0.0 if ticks is None else 2 * np.pi * robot.wheel_radius_m / ticks,
        track_m=robot.track_m,
    )


def route_scenario(
    rng: np.random.Generator,
    *,
    rough: RoughMap | None = None,
    rig: CampusRig | None = None,
    frame_every_m: float = 4.0,
    laps: int = 1,
    waypoints: FloatArray | None = None,
    max_frames: int | None = None,
    association: str = "jcbb",
    use_vanishing_points: bool = True,
) -> RouteResult:
    """Drive the campus loop; EKF with odometry prediction and visual updates every ``frame_every_m``
    (``association`` as in :func:`table1_scenario`; with ``"jcbb"`` each frame is associated jointly and
    fused by the iterated EKF, :meth:`RoughMapLocalizer.update_frame`). ``use_vanishing_points=False``
    leaves the vanishing points out.

    The prediction's Q comes from the encoder error model that drives the simulated robot
    (:func:`odometry_model`: random slip of 2 cm and 0.01 rad per square-root metre); the localiser's
    generic default (0.01 rad/s heading noise) gave a heading variance ten times too small per metre,
    which made the route NEES 7.3 over 50 runs (band [2.36, 3.72]). ``RouteResult.nis`` holds the NIS of
    every fused observation per feature type (:func:`nis_summary`)."""
    rough = load_example_map() if rough is None else rough
    rig = CampusRig() if rig is None else rig
    rng_world, rng_route, rng_img, rng_prior = rng.spawn(4)
    world = CampusWorld.from_rough_map(rough, rng_world)
    wp = campus_waypoints() if waypoints is None else waypoints
    route = simulate_route(wp, rng_route, frame_every_m=frame_every_m, laps=laps)
    gt = route.ground_truth
    start = rough.start
    P0 = start.cov if start is not None else _prior_cov((1.0, 1.0, 3.0))
    mean0 = rng_prior.multivariate_normal(gt.poses[0], P0)
    frames = route.frame_steps if max_frames is None else route.frame_steps[:max_frames]
    n_steps = len(gt) if max_frames is None else int(frames[-1]) + 1
    loc = RoughMapLocalizer(rough, rig.camera, motion=odometry_model())
    loc.start(mean0, P0)
    front = _frontend(rig)
    odo = route.odometry
    nis: dict[str, list[float]] = {k: [] for k in NIS_DOF}
    est = np.empty((n_steps, 3))
    covs, nees, ftimes = [], [], []
    matched = {"wall": 0, "vanishing_point": 0, "corner": 0}
    observed = dict.fromkeys(matched, 0)
    frame_set = set(int(f) for f in frames)
    for n in range(n_steps):
        if n in frame_set:
            left, right, _ = render_stereo(world, gt.poses[n], rig, rng_img)
            feats = front.process(left, right, rng_img)
            vps = feats.vanishing_points if use_vanishing_points else []
            if association == "jcbb":
                ups = loc.update_frame(feats.walls, vps, feats.corners)
            else:
                ups = (
                    loc.update_walls(feats.walls),
                    loc.update_vanishing_points(vps),
                    loc.update_corners(feats.corners),
                )
            for up in ups:
                matched[up.kind] += up.n_matched
                observed[up.kind] += up.n_observed
                nis[up.kind] += [m[3] for m in up.matches]
            e = loc.pose - gt.poses[n]
            e[2] = wrap_angle(e[2])
            P = loc.pose_cov
            covs.append(P)
            nees.append(float(e @ np.linalg.solve(P, e)))
            ftimes.append(gt.t_s[n])
        est[n] = loc.pose
        if n + 1 < n_steps:
            loc.predict(odo.v_mps[n], odo.omega_radps[n], float(odo.t_s[n + 1] - odo.t_s[n]))
    t = gt.t_s[:n_steps]
    ref = Trajectory(t, gt.poses[:n_steps])
    est_traj = Trajectory(t, est)
    sub = OdometryLog(odo.t_s[:n_steps], odo.v_mps[:n_steps], odo.omega_radps[:n_steps])
    dr = integrate_odometry(sub, mean0)
    return RouteResult(
        ref,
        est_traj,
        dr,
        np.array(ftimes),
        np.array(covs),
        np.array(nees),
        matched,
        observed,
        float(ate(ref, est_traj, align=False).rmse_m),
        float(ate(ref, dr, align=False).rmse_m),
        {k: np.array(v) for k, v in nis.items()},
    )


def plot_route(path: Path, rough: RoughMap, res: RouteResult) -> Path:
    from matplotlib.figure import Figure

    fig = Figure(figsize=(8, 6))
    ax = fig.add_subplot()
    for b in rough.buildings:
        p = np.vstack([b.polygon_xy, b.polygon_xy[:1]])
        ax.plot(p[:, 0], p[:, 1], color="0.3", lw=1.2)
    for label, tr, col in (
        ("ground truth", res.ground_truth, "k"),
        ("EKF (rough map + stereo)", res.estimate, "tab:blue"),
        ("dead reckoning", res.dead_reckoning, "tab:red"),
    ):
        ax.plot(tr.xy[:, 0], tr.xy[:, 1], color=col, lw=1.2, label=label)
    idx = np.searchsorted(res.estimate.t_s, res.frame_times_s)
    for k, i in enumerate(idx[::3]):
        ell = covariance_ellipse(res.estimate.xy[i], res.frame_covs[3 * k][:2, :2])
        ax.plot(ell[:, 0], ell[:, 1], color="tab:blue", lw=0.7, alpha=0.7)
    ax.set_aspect("equal", adjustable="datalim")
    ax.grid(True, alpha=0.4)
    ax.legend(loc="best", fontsize="small")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_title("Campus route: 95% ellipses every third frame")
    return save_figure(path, fig)


# ----------------------------------------------------------------------------- Monte Carlo
def table1_montecarlo(n_runs: int, seed: int = 0) -> dict[str, Any]:
    """Coverage of the 95% ellipse and final stds over ``n_runs`` random views and start poses."""
    inside, finals = 0, []
    for k in range(n_runs):
        r = table1_scenario(np.random.default_rng([seed, k]), jitter=True)
        inside += r.inside_95
        s = r.records[-1].std
        finals.append([s[0], s[1], np.rad2deg(s[2])])
    f = np.array(finals)
    below = np.all(f <= np.array(PAPER_FINAL_STD), axis=1)
    return {
        "n_runs": n_runs,
        "inside_95_fraction": inside / n_runs,
        "std_at_or_below_paper_fraction": float(below.mean()),
        "final_std_median_m_m_deg": np.median(f, axis=0).tolist(),
    }


def route_montecarlo(n_runs: int, seed: int = 0, **kwargs: Any) -> dict[str, Any]:
    """Average NEES (per frame, over runs) against the 95% chi-square band; ATE vs dead reckoning."""
    nees_runs, ates, ates_dr = [], [], []
    nis: dict[str, list[FloatArray]] = {k: [] for k in NIS_DOF}
    for k in range(n_runs):
        r = route_scenario(np.random.default_rng([seed, 1000 + k]), **kwargs)
        nees_runs.append(r.frame_nees)
        ates.append(r.ate_rmse_m)
        ates_dr.append(r.ate_rmse_odometry_m)
        for kind in NIS_DOF:
            nis[kind].append(r.nis.get(kind, np.zeros(0)))
    n = min(len(v) for v in nees_runs)
    values = np.array([v[:n] for v in nees_runs])
    ct = consistency_test(values, dof=3)
    return {
        "n_runs": n_runs,
        "n_frames": n,
        # Bar-Shalom: per frame, the run average against chi2(N dof)/N, and the share of frames inside;
        # the average over runs and frames against its own band chi2(N T dof)/(N T)
        "nees": ct.summary(),
        "nees_time_average": ct.time_average,
        "nees_time_average_band": list(ct.time_average_band),
        "nees_step_band": list(ct.band),
        "nees_fraction_of_frames_in_step_band": ct.fraction_inside,
        "ate_rmse_m_mean": float(np.mean(ates)),
        "ate_rmse_odometry_m_mean": float(np.mean(ates_dr)),
        **nis_summary({k: np.concatenate(v) for k, v in nis.items()}),
    }


# ----------------------------------------------------------------------------- run folders
def _table1_metrics(res: Table1Result) -> dict[str, Any]:
    s = res.records[-1].std
    return {
        "table1": res.rows(),
        "final_std_m_m_deg": [float(s[0]), float(s[1]), float(np.rad2deg(s[2]))],
        "paper_final_std_m_m_deg": list(PAPER_FINAL_STD),
        "final_std_at_or_below_paper": bool(
            np.all(np.array([s[0], s[1], np.rad2deg(s[2])]) <= PAPER_FINAL_STD)
        ),
        "true_pose_inside_95": res.inside_95,
        "table1_matches": {k: list(v) for k, v in res.counts.items()},
    }


def _write_pose_table(folder: Path, res: Table1Result) -> None:
    rows = ["feature,x_m,y_m,theta_rad,cov_xx,cov_xy,cov_xt,cov_yy,cov_yt,cov_tt"]
    for r in res.records:
        c = r.cov
        rows.append(
            ",".join(
                [r.label]
                + [f"{v:.9g}" for v in (*r.mean, c[0, 0], c[0, 1], c[0, 2], c[1, 1], c[1, 2], c[2, 2])]
            )
        )
    atomic_write_text(folder / "pose_after_each_feature.csv", "\n".join(rows) + "\n")
    atomic_write_text(folder / "table1.txt", table1_text(res) + "\n")


def run_campus(
    folder: Path,
    *,
    seed: int = 0,
    n_montecarlo: int = 0,
    max_frames: int | None = None,
    on_stage: StageCallback = ignore_stage,
    report: Report | None = None,
) -> dict[str, Any]:
    """Table 1 + one campus lap (+ optional Monte Carlo) into ``folder``; returns the metrics."""
    import cv2

    from visnav.eval.tum import write_tum

    rough = load_example_map()
    own_report = report is None
    report = Report("visnav localize: rough-map stereo localisation (campus)") if report is None else report
    on_stage("Table 1: one view, four feature types")
    t1 = table1_scenario(np.random.default_rng([seed, 1]), rough=rough)
    _write_pose_table(folder, t1)
    plot_table1(folder / "ellipses_table1.png", rough, t1)
    atomic_write_bytes_png(folder / "table1_view.png", cv2, np.hstack(t1.images))
    on_stage("campus route with odometry")
    rr = route_scenario(np.random.default_rng([seed, 2]), rough=rough, max_frames=max_frames)
    write_tum(folder / "trajectory_gt.tum", rr.ground_truth)
    write_tum(folder / "trajectory_est.tum", rr.estimate)
    write_tum(folder / "trajectory_odom.tum", rr.dead_reckoning)
    plot_route(folder / "route.png", rough, rr)
    metrics: dict[str, Any] = {"seed": seed, **_table1_metrics(t1)}
    ct = consistency_test(rr.frame_nees[None, :], dof=3)
    metrics.update(
        {
            "ate_rmse_m": rr.ate_rmse_m,
            "ate_rmse_odometry_m": rr.ate_rmse_odometry_m,
            # one run: each frame's NEES against the one-sample band chi2(3), and the whole-run time
            # average against its own band chi2(3 T)/T (Bar-Shalom 2001, Sec. 5.4.2)
            "nees": ct.summary(),
            "nees_time_average": ct.time_average,
            "nees_time_average_band": list(ct.time_average_band),
            "nees_step_band": list(ct.band),
            "nees_fraction_of_frames_in_step_band": ct.fraction_inside,
            "nees_runs": 1,
            "route_frames": len(rr.frame_nees),
            "route_matched": rr.matched,
            "route_observed": rr.observed,
            **rr.nis_summary(),
        }
    )
    if n_montecarlo > 0:
        on_stage(f"Monte Carlo: {n_montecarlo} runs")
        mc_t1 = table1_montecarlo(n_montecarlo, seed)
        mc_route = route_montecarlo(n_montecarlo, seed, rough=rough, max_frames=max_frames)
        metrics["table1_montecarlo"] = mc_t1
        metrics["route_montecarlo"] = mc_route
        for key in ("nees", "nees_time_average", "nees_time_average_band", "nees_step_band",
                    "nees_fraction_of_frames_in_step_band"):
            metrics[key] = mc_route[key]
        metrics["nees_runs"] = n_montecarlo
        metrics.update({k: v for k, v in mc_route.items() if k.startswith("nis_")})
    on_stage("writing metrics and report")
    sec = report.add_section(
        "Rough-map localisation (paper 000-1)",
        "Stereo pairs rendered from a campus whose buildings differ from the rough map by "
        "draws from the map's own uncertainty; features come from the pixels (SAD disparity, "
        "walls, skylines, vanishing points, corners).",
    )
    sec.add_headline(  # Bar-Shalom: the run average over frames against its own band chi2(N T dof)/(N T)
        "NEES, time average", metrics["nees_time_average"], band=metrics["nees_time_average_band"],
        lower_is_better=False,
    )
    sec.add_table(
        ["feature", "x (m)", "std", "y (m)", "std", "theta (deg)", "std"],
        [
            [r["feature"], r["x_m"], r["x_std_m"], r["y_m"], r["y_std_m"], r["theta_deg"], r["theta_std_deg"]]
            for r in t1.rows()
        ],
        caption="Table 1 (this run)",
    )
    sec.add_image(
        Path(folder.name) / "ellipses_table1.png" if not own_report else "ellipses_table1.png",
        "Uncertainty ellipses after each feature type (cf. paper Fig. 3)",
    )
    sec.add_image(Path(folder.name) / "route.png" if not own_report else "route.png", "Campus route")
    sec.add_metrics({k: v for k, v in metrics.items() if k != "table1"})
    save_json(folder / "metrics.json", metrics)
    if own_report:
        report.write(folder / "report.html")
    return metrics


def atomic_write_bytes_png(path: Path, cv2: Any, image: NDArray[np.uint8]) -> None:
    from visnav.io import atomic_write_bytes

    ok, buf = cv2.imencode(".png", image)
    if not ok:
        raise RuntimeError(f"could not encode {path.name}")
    atomic_write_bytes(path, buf.tobytes())


def demo_section(
    folder: Path, report: Report, *, seed: int = 0, on_stage: StageCallback = ignore_stage
) -> dict:
    """Table 1 and the first 12 frames of the campus lap (< 60 s) into ``folder``, a section in ``report``."""
    folder.mkdir(parents=True, exist_ok=True)
    return run_campus(folder, seed=seed, max_frames=12, on_stage=on_stage, report=report)


# ----------------------------------------------------------------------------- user data
def _read_calibration(path: Path) -> tuple[StereoCamera, float | None]:
    import yaml

    if not path.is_file():
        raise DataNotFoundError(f"calibration file {path} does not exist")
    try:
        data = yaml.safe_load(path.read_text(encoding="utf-8"))
    except yaml.YAMLError as exc:
        raise DataFormatError(path, f"not valid YAML: {exc}") from None
    if not isinstance(data, dict):
        raise DataFormatError(path, "expected a mapping with focal_px, cx_px, cy_px, baseline_m")
    for key in ("focal_px", "cx_px", "cy_px", "baseline_m"):
        if key not in data:
            raise DataFormatError(path, f"missing field {key!r}")
        if not isinstance(data[key], int | float):
            raise DataFormatError(path, f"field {key!r} must be a number, got {data[key]!r}")
    h = data.get("camera_height_m")
    return StereoCamera(
        float(data["focal_px"]),
        float(data["baseline_m"]),
        float(data["cx_px"]),
        float(data["cy_px"]),
        int(data.get("width_px", 0)),
        int(data.get("height_px", 0)),
    ), (None if h is None else float(h))


def read_odometry(path: Path) -> OdometryLog:
    """Odometry from a TUM trajectory (poses -> (v, omega) between stamps) or a CSV
    ``t_s,v_mps,omega_radps``."""
    from visnav.eval.tum import read_tum

    if not path.is_file():
        raise DataNotFoundError(f"odometry file {path} does not exist")
    if path.suffix.lower() == ".csv":
        lines = path.read_text(encoding="utf-8").splitlines()
        if not lines or [c.strip() for c in lines[0].split(",")] != ["t_s", "v_mps", "omega_radps"]:
            raise DataFormatError(path, "CSV odometry needs the header t_s,v_mps,omega_radps", line=1)
        rows = []
        for i, line in enumerate(lines[1:], start=2):
            if not line.strip():
                continue
            try:
                rows.append([float(c) for c in line.split(",")])
            except ValueError:
                raise DataFormatError(path, f"not three numbers: {line!r}", line=i) from None
            if len(rows[-1]) != 3:
                raise DataFormatError(path, f"expected 3 columns, got {len(rows[-1])}", line=i)
        a = np.array(rows)
        try:
            return OdometryLog(a[:, 0], a[:, 1], a[:, 2])
        except ValueError as exc:
            raise DataFormatError(path, str(exc)) from None
    traj = read_tum(path)
    t, p = traj.t_s, traj.poses
    dt = np.diff(t)
    c, s = np.cos(p[:-1, 2]), np.sin(p[:-1, 2])
    d = np.diff(p[:, :2], axis=0)
    ds = c * d[:, 0] + s * d[:, 1]
    dth = wrap_angle(np.diff(p[:, 2]))
    return OdometryLog(t, np.append(ds / dt, 0.0), np.append(dth / dt, 0.0))


def _image_pairs(images: Path) -> list[tuple[float, Path, Path]]:
    left, right = images / "left", images / "right"
    if not left.is_dir() or not right.is_dir():
        raise DataNotFoundError(
            f"{images} must contain left/ and right/ folders of images named by time stamp"
        )
    pairs = []
    for f in sorted(left.iterdir()):
        if f.suffix.lower() not in (".png", ".jpg", ".jpeg", ".pgm", ".ppm", ".bmp"):
            continue
        try:
            t = float(f.stem)
        except ValueError:
            raise DataFormatError(f, "image names must be time stamps in seconds, e.g. 12.500.png") from None
        r = right / f.name
        if not r.is_file():
            raise DataNotFoundError(f"{r} is missing (every left image needs a right image of the same name)")
        pairs.append((t, f, r))
    if not pairs:
        raise DataNotFoundError(f"no images in {left}")
    return sorted(pairs)


def run_user_data(
    folder: Path, map_path: Path, images: Path, odometry: Path, *, on_stage: StageCallback = ignore_stage
) -> dict[str, Any]:
    """Localise a user's recording on their rough map; writes estimate, covariances, figure, metrics."""
    import cv2

    from visnav.eval.tum import write_tum
    from visnav.maps.rough_map import read_geojson

    on_stage("reading map, calibration, odometry")
    rough = read_geojson(map_path)
    if rough.start is None:
        raise DataFormatError(map_path, "the map needs a 'start' feature (the prior pose) for localisation")
    cam, cam_h = _read_calibration(images / "calibration.yaml")
    odo = read_odometry(odometry)
    pairs = _image_pairs(images)
    first = cv2.imread(str(pairs[0][1]), cv2.IMREAD_GRAYSCALE)
    if first is None:
        raise DataFormatError(pairs[0][1], "cannot decode image")
    if cam.width_px == 0:
        cam = StereoCamera(cam.focal_px, cam.baseline_m, cam.cx_px, cam.cy_px, first.shape[1], first.shape[0])
    front = StereoFrontEnd(cam, camera_height_m=cam_h)
    loc = RoughMapLocalizer(rough, cam)
    loc.start(rough.start.mean, rough.start.cov)
    on_stage(f"localising {len(pairs)} stereo pairs")
    t_now = float(odo.t_s[0])
    poses, times, covs = [loc.pose], [t_now], [loc.pose_cov]
    counts = {"wall": [0, 0], "vanishing_point": [0, 0], "corner": [0, 0]}
    nis: dict[str, list[float]] = {k: [] for k in NIS_DOF}
    for t, lf, rf in pairs:
        t_now = _predict_until(loc, odo, t_now, t)
        left, right = cv2.imread(str(lf), cv2.IMREAD_GRAYSCALE), cv2.imread(str(rf), cv2.IMREAD_GRAYSCALE)
        if left is None or right is None:
            raise DataFormatError(lf if left is None else rf, "cannot decode image")
        feats = front.process(left, right)
        for up in (
            loc.update_walls(feats.walls),
            loc.update_vanishing_points(feats.vanishing_points),
            loc.update_corners(feats.corners),
        ):
            counts[up.kind][0] += up.n_matched
            counts[up.kind][1] += up.n_observed
            nis[up.kind] += [m[3] for m in up.matches]
        if t > times[-1]:
            poses.append(loc.pose)
            times.append(t)
            covs.append(loc.pose_cov)
    on_stage("writing results")
    est = Trajectory(np.array(times), np.array(poses))
    write_tum(folder / "trajectory_est.tum", est)
    save_json(folder / "covariances.json", {"t_s": times, "cov": [c.tolist() for c in covs]})
    s = np.sqrt(np.diag(covs[-1]))
    metrics = {
        "map": str(map_path),
        "images": str(images),
        "odometry": str(odometry),
        "n_pairs": len(pairs),
        "final_pose": poses[-1].tolist(),
        "final_std_m_m_deg": [float(s[0]), float(s[1]), float(np.rad2deg(s[2]))],
        "matched_observed": counts,
        **nis_summary({k: np.array(v) for k, v in nis.items()}),
    }
    save_json(folder / "metrics.json", metrics)
    return metrics


def _predict_until(loc: RoughMapLocalizer, odo: OdometryLog, t_from: float, t_to: float) -> float:
    """Apply the odometry samples between ``t_from`` and ``t_to`` (sample i holds until i + 1)."""
    if t_to <= t_from:
        return t_from
    ts = odo.t_s
    k = int(np.searchsorted(ts, t_from, side="right") - 1)
    t = t_from
    while t < t_to:
        k = max(k, 0)
        t_next = min(t_to, ts[k + 1]) if k + 1 < len(ts) else t_to
        v, w = (odo.v_mps[k], odo.omega_radps[k]) if k < len(ts) else (0.0, 0.0)
        if t_next > t:
            loc.predict(float(v), float(w), float(t_next - t))
        t = t_next
        k += 1
    return t


def check_world(name: str) -> None:
    if name != "campus":
        raise ConfigError(f"--world ({name!r}) must be one of: campus, city (city needs --map)")
