"""``visnav localize --world city``: rough-map localisation in a city built from a real map (paper 000-1).

The true world is the map with a real map's errors (:class:`visnav.sim.city.MapErrorModel`); the filter
sees only the map (with the uncertainty its import states) and noise models from a **calibration**
(:class:`CityCalibration`), measured once on calibration seeds of the tune city (``benchmarks/
localize_city_calibration.py``, shipped as ``visnav/data/calibration/city.json``), never on the
reported world: the odometry's random slip per square-root metre (from ground truth against odometry
over 20 m windows) and the front end's covariance scales (95th percentile of the NIS of each
observation against its true map feature, as on the campus).

Three experiments per city (each from pixels):

* :func:`city_route`: a 1-2 km tour along the streets, odometry prediction and a stereo frame every
  ``frame_every_m``; ATE against dead reckoning and the NEES per frame.
* :func:`city_table1`: the paper's Table 1 in this city: a view of a building corner with two walls
  and sky (chosen on the map, :func:`table1_view`), 50 starts from the paper's prior (10 m, 10 m,
  10 deg), walls, vanishing point 1, vanishing point 2 and corner fused in turn; per row the mean std
  over the starts and the share of starts whose true pose lies in the 95% ellipse.
* :func:`city_global_start`: starts 50 m / any heading away (:class:`~visnav.localization.global_start.
  GlobalStart` particles, handed over to the EKF): success rate and distance to convergence.
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from visnav.errors import ConfigError, DataFormatError
from visnav.estimation.consistency import consistency_test
from visnav.estimation.motion import integrate_odometry
from visnav.eval.metrics import ate
from visnav.geometry import wrap_angle
from visnav.localization.frontend import StereoFrontEnd
from visnav.localization.global_start import GlobalStart
from visnav.localization.localizer import RoughMapLocalizer
from visnav.localization.motion import SlipOdometryModel
from visnav.maps.rough_map import RoughMap
from visnav.pipelines.odometry import StageCallback, ignore_stage
from visnav.sensors import OdometryLog
from visnav.sim.campus import CampusRig, simulate_route
from visnav.sim.city import (
    CityWorld,
    MapErrorModel,
    driving_line,
    kitti_rig,
    paper_rig,
    render_city_stereo,
    street_route,
)
from visnav.sim.odometry import EncoderErrorModel
from visnav.sim.robot import DiffDriveParams
from visnav.trajectory import Trajectory
from visnav.vision.skyline import SkylineDetector
from visnav.vision.stereo import SADStereo
from visnav.vision.walls import WallExtractor

FloatArray = NDArray[np.float64]

RIGS = ("paper", "paper-small", "kitti")
PAPER_PRIOR_STD = (10.0, 10.0, 10.0)
PAPER_FINAL_STD = (6.2, 3.6, 3.0)
TABLE1_LABELS = ("initial", "walls", "vanishing point 1", "vanishing point 2", "corner")
CHI2_95 = {2: 5.991464547107979, 3: 7.814727903251178}
#: A row "narrows" a std when it lowers it by at least this fraction (the paper's corner row: 3%).
NARROWING_FRACTION = 0.02
#: The city and KITTI front ends' foot test (``WallExtractor.max_bottom_height_m`` [m] and
#: ``hidden_foot_rows`` at 320 px wide, scaled with the width), chosen on Karlsruhe seeds 1-5 at
#: 320 x 240 (docs/evaluation.md): tree crowns are walls that float; a facade behind a parked car does not.
WALL_MAX_FOOT_M, WALL_HIDDEN_FOOT_ROWS = 1.5, 4


def hidden_foot_rows(width_px: int) -> int:
    """:data:`WALL_HIDDEN_FOOT_ROWS` for an image ``width_px`` wide (chosen at 320 px)."""
    return max(1, round(WALL_HIDDEN_FOOT_ROWS * width_px / 320.0))


def make_rig(name: str) -> CampusRig:
    """``paper`` (640 x 480, 70 deg, b = 0.5 m, 1.2 m high), ``paper-small`` (the same at 320 x 240) or
    ``kitti`` (1242 x 375, f = 721.5 px, b = 0.54 m, 1.65 m high)."""
    if name == "paper":
        return paper_rig(640, 480)
    if name == "paper-small":
        return paper_rig(320, 240)
    if name == "kitti":
        return kitti_rig()
    raise ConfigError(f"--rig ({name!r}) must be one of: {', '.join(RIGS)}")


def city_frontend(rig: CampusRig, *, pitch_rad: float = 0.0, roll_rad: float = 0.0) -> StereoFrontEnd:
    """The front end with its pixel sizes scaled to the image width (640 px is the reference): disparity
    range down to 4 m, SAD window 11 (7 below 480 px), shortest wall and skyline segment 4% of the width;
    a wall must stand on the ground (its foot at most ``WALL_MAX_FOOT_M`` up, unless something nearer
    hides it from below within :func:`hidden_foot_rows` rows: a parked car; a tree crown floats);
    a corner is kept only where an observed wall ends within one SAD window of it
    (:func:`~visnav.localization.frontend.corners_at_wall_ends`: in a city most jumps of the skyline are
    tree crowns, vehicles and cloud borders)."""
    cam = rig.camera
    scale = rig.width_px / 640.0
    n_disp = int(min(256, 16 * np.ceil(cam.fb / 4.0 / 16)))
    block = 11 if rig.width_px >= 480 else 7
    stereo = SADStereo(
        num_disparities=n_disp,
        block_size=block,
        uniqueness_ratio=15,
        speckle_window_size=int(100 * scale),
        speckle_range=2,
    )
    walls = WallExtractor(
        cam,
        camera_height_m=rig.camera_height_m,
        floor_height_m=3.0,
        min_height_m=1.0,
        min_disparity_px=2.0 * scale,
        jump_px=1.0,
        min_columns=max(12, round(25 * scale)),
        max_bottom_height_m=WALL_MAX_FOOT_M,
        hidden_foot_rows=hidden_foot_rows(rig.width_px),
        pitch_rad=pitch_rad,
        roll_rad=roll_rad,
    )
    sky = SkylineDetector(
        cam,
        min_segment_px=max(15, round(30 * scale)),
        disparity_erode_px=block + 2,
        corner_window_px=(3, max(8, round(12 * scale))),
        pitch_rad=pitch_rad,
        roll_rad=roll_rad,
    )
    return StereoFrontEnd(cam, stereo=stereo, walls=walls, skyline=sky, corner_wall_px=float(block))


def load_map(path: str | Path) -> RoughMap:
    """A rough map from a GeoJSON file or an OpenStreetMap extract (``.osm``, imported on the fly)."""
    from visnav.maps.osm import read_osm
    from visnav.maps.rough_map import read_geojson

    p = Path(path)
    return read_osm(p) if p.suffix.lower() == ".osm" else read_geojson(p)


def read_route(path: str | Path) -> FloatArray:
    """Waypoints from a text file of ``x_m y_m`` (or ``x_m,y_m``) lines in the map frame (# comments)."""
    p = Path(path)
    pts = []
    for i, line in enumerate(p.read_text(encoding="utf-8").splitlines(), start=1):
        text = line.split("#")[0].replace(",", " ").split()
        if not text:
            continue
        if len(text) != 2:
            raise DataFormatError(p, f"expected 'x_m y_m', got {line.strip()!r}", line=i)
        try:
            pts.append([float(text[0]), float(text[1])])
        except ValueError:
            raise DataFormatError(p, f"not two numbers: {line.strip()!r}", line=i) from None
    if len(pts) < 2:
        raise DataFormatError(p, f"a route needs at least 2 waypoints, got {len(pts)}")
    return np.array(pts)


# ----------------------------------------------------------------------------- plots
def draw_map(ax: Any, rough: RoughMap, *, streets: bool = True) -> None:
    """Buildings (grey outlines), streets (light) and the map's attribution in the corner."""
    if streets:
        for st in rough.streets:
            ax.plot(st.line_xy[:, 0], st.line_xy[:, 1], color="0.85", lw=1.5, zorder=0)
    for b in rough.buildings:
        p = np.vstack([b.polygon_xy, b.polygon_xy[:1]])
        ax.plot(p[:, 0], p[:, 1], color="0.3", lw=0.8)
    if rough.attribution:
        ax.text(
            0.99,
            0.01,
            rough.attribution,
            transform=ax.transAxes,
            ha="right",
            va="bottom",
            fontsize=7,
            color="0.2",
            bbox={"facecolor": "white", "alpha": 0.7, "lw": 0},
        )


def plot_map(path: Path, rough: RoughMap, *, title: str = "", route_xy: FloatArray | None = None) -> Path:
    from matplotlib.figure import Figure

    from visnav.eval.plots import save_figure

    fig = Figure(figsize=(8, 8))
    ax = fig.add_subplot()
    draw_map(ax, rough)
    if route_xy is not None:
        ax.plot(route_xy[:, 0], route_xy[:, 1], color="tab:blue", lw=1.5, label="route")
        ax.legend(loc="upper right", fontsize="small")
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("x (east) [m]")
    ax.set_ylabel("y (north) [m]")
    ax.set_title(title or rough.name)
    return save_figure(path, fig)


# ----------------------------------------------------------------------------- calibration
@dataclass(frozen=True)
class CityCalibration:
    """The filter's noise models, measured on calibration runs (never on a reported world)."""

    distance_std_m_per_sqrt_m: float = 0.03
    yaw_std_rad_per_sqrt_m: float = 0.012
    wall_cov_scale: float = 1.6
    vp_var_scale: float = 1.5
    corner_cov_scale: float = 1.1
    measured_on: str = "generic defaults (no calibration file)"

    @classmethod
    def load(cls, path: str | Path | None = None) -> CityCalibration:
        """The shipped calibration (``visnav/data/calibration/city.json``) or ``path``."""
        p = (
            Path(str(resources.files("visnav") / "data" / "calibration" / "city.json"))
            if path is None
            else Path(path)
        )
        if not p.is_file():
            return cls()
        try:
            data = json.loads(p.read_text(encoding="utf-8"))
            return cls(**{k: data[k] for k in cls.__dataclass_fields__ if k in data})
        except (json.JSONDecodeError, TypeError) as exc:
            raise DataFormatError(p, f"not a city calibration: {exc}") from None

    def odometry(self) -> SlipOdometryModel:
        return SlipOdometryModel(
            distance_std_m_per_sqrt_m=self.distance_std_m_per_sqrt_m,
            yaw_std_rad_per_sqrt_m=self.yaw_std_rad_per_sqrt_m,
        )

    def localizer(self, rough: RoughMap, rig: CampusRig, **overrides: Any) -> RoughMapLocalizer:
        """The EKF with these noise models; features are predicted out to where a wall's disparity is
        2.5 px (at most 80 m), and the joint search is limited to 6 walls, 6 corners, the 4 most compatible
        map features per observation and 600 nodes
        (candidates pre-gated at 99.9% when the prior is tight); ``overrides``: other
        :class:`RoughMapLocalizer` options."""
        options: dict[str, Any] = dict(
            motion=self.odometry(),
            wall_cov_scale=self.wall_cov_scale,
            vp_var_scale=self.vp_var_scale,
            corner_cov_scale=self.corner_cov_scale,
            max_range_m=float(min(80.0, rig.camera.fb / 2.5)),
            max_assoc_walls=6,
            max_assoc_corners=6,
            max_nodes=600,
            pregate_probability=0.999,
            max_candidates=4,
        )
        return RoughMapLocalizer(rough, rig.camera, **(options | overrides))


def city_encoder_errors(rng: np.random.Generator) -> EncoderErrorModel:
    """The simulated robot's odometry errors, drawn per world (the filter is not told them): wheel radii
    1 +- 0.02%, yaw drift +- 1e-4 rad/m, random slip 0.5-1.5 cm and 0.002-0.005 rad per square-root metre
    (a car-sized platform, :data:`CITY_ROBOT`; the first drafts' 0.004-0.012 rad/sqrt(m) on a 0.3 m track
    made dead reckoning drift by a quarter of the distance)."""
    return EncoderErrorModel(
        left_radius_scale=1.0 + rng.normal(0, 0.0002),
        right_radius_scale=1.0 + rng.normal(0, 0.0002),
        yaw_drift_rad_per_m=float(rng.uniform(-1e-4, 1e-4)),
        distance_noise_std_m_per_sqrt_m=float(rng.uniform(0.005, 0.015)),
        yaw_noise_std_rad_per_sqrt_m=float(rng.uniform(0.002, 0.005)),
    )


#: The city robot: car-sized wheels and track (KITTI's platform is a car).
CITY_ROBOT = DiffDriveParams(wheel_radius_m=0.3, track_m=1.5, robot_radius_m=1.0)


def slip_from_ground_truth(gt: Trajectory, odo: OdometryLog, window_m: float = 20.0) -> tuple[float, float]:
    """Odometry slip stds per square-root metre, measured as a user would: over windows of ``window_m``
    the along-track and heading error of the odometry increment against the ground truth increment,
    RMS divided by the square root of the window length. Systematic errors add to both."""
    dr = integrate_odometry(odo, gt.poses[0])
    step = np.hypot(*np.diff(gt.poses[:, :2], axis=0).T)
    s = np.concatenate([[0.0], np.cumsum(step)])
    edges = np.searchsorted(s, np.arange(0.0, s[-1], window_m))
    e_d, e_t, lens = [], [], []
    for a, b in zip(edges[:-1], edges[1:], strict=True):
        if b <= a:
            continue
        g0, g1 = gt.poses[a], gt.poses[b]
        o0, o1 = dr.poses[a], dr.poses[b]
        dg = np.hypot(*(g1[:2] - g0[:2]))
        do = np.hypot(*(o1[:2] - o0[:2]))
        e_d.append(do - dg)
        e_t.append(float(wrap_angle((o1[2] - o0[2]) - (g1[2] - g0[2]))))
        lens.append(s[b] - s[a])
    L = np.array(lens)
    if L.size < 3:
        raise ConfigError("the calibration route is too short to measure the odometry slip")
    return float(np.sqrt(np.mean(np.array(e_d) ** 2 / L))), float(np.sqrt(np.mean(np.array(e_t) ** 2 / L)))


# ----------------------------------------------------------------------------- the city
@dataclass(frozen=True)
class City:
    """A drawn city: the map, the true world, the route waypoints and the driven route."""

    rough: RoughMap
    world: CityWorld
    waypoints: FloatArray
    ground_truth: Trajectory
    odometry: OdometryLog
    frame_steps: NDArray[np.int64]
    encoder: EncoderErrorModel


def build_city(
    rough: RoughMap,
    rng: np.random.Generator,
    *,
    waypoints: FloatArray | None = None,
    route_length_m: float = 1200.0,
    frame_every_m: float = 5.0,
    errors: MapErrorModel | None = None,
    speed_mps: float = 2.0,
) -> City:
    """Route (auto: along the streets, driven in a lane off the map's centre lines, :func:`driving_line`; or
    ``waypoints``, driven as given), true world, drive with drawn odometry errors."""
    r_route, r_world, r_odo, r_drive = rng.spawn(4)
    if waypoints is None:
        on_map = street_route(rough, r_route, length_m=route_length_m)
        wp = driving_line(rough, on_map, errors or MapErrorModel(), r_route)
    else:
        wp = waypoints
    world = CityWorld.from_rough_map(rough, r_world, errors, route_xy=wp)
    enc = city_encoder_errors(r_odo)
    route = simulate_route(
        wp,
        r_drive,
        dt_s=0.2,
        frame_every_m=frame_every_m,
        laps=1,
        max_speed_mps=speed_mps,
        errors=enc,
        robot=CITY_ROBOT,
        max_duration_s=20000.0,
    )
    return City(rough, world, wp, route.ground_truth, route.odometry, route.frame_steps, enc)


def _predict(loc: RoughMapLocalizer, odo: OdometryLog, a: int, b: int) -> None:
    for n in range(a, b):
        loc.predict(float(odo.v_mps[n]), float(odo.omega_radps[n]), float(odo.t_s[n + 1] - odo.t_s[n]))


@dataclass(frozen=True)
class CityRouteResult:
    ground_truth: Trajectory
    estimate: Trajectory
    dead_reckoning: Trajectory
    frame_nees: FloatArray
    frame_covs: FloatArray
    frame_steps: NDArray[np.int64]
    matched: dict[str, int]
    observed: dict[str, int]
    nis: dict[str, FloatArray]
    ate_rmse_m: float
    ate_rmse_odometry_m: float
    length_m: float


def city_route(
    city: City,
    rig: CampusRig,
    calib: CityCalibration,
    rng: np.random.Generator,
    *,
    max_frames: int | None = None,
    prior_std: tuple[float, float, float] = (1.0, 1.0, 3.0),
    on_frame: Any = None,
) -> CityRouteResult:
    """Track the route from a prior of ``prior_std`` (m, m, deg) about the true start."""
    gt, odo = city.ground_truth, city.odometry
    frames = city.frame_steps if max_frames is None else city.frame_steps[:max_frames]
    n_steps = len(gt) if max_frames is None else int(frames[-1]) + 1
    r_prior, r_img = rng.spawn(2)
    P0 = np.diag([prior_std[0] ** 2, prior_std[1] ** 2, np.deg2rad(prior_std[2]) ** 2])
    mean0 = r_prior.multivariate_normal(gt.poses[0], P0)
    loc = calib.localizer(city.rough, rig)
    loc.start(mean0, P0)
    front = city_frontend(rig)
    est = np.empty((n_steps, 3))
    nees, covs = [], []
    nis: dict[str, list[float]] = {"wall": [], "vanishing_point": [], "corner": []}
    matched = dict.fromkeys(nis, 0)
    observed = dict.fromkeys(nis, 0)
    last = 0
    for k, n in enumerate(frames):
        _predict(loc, odo, last, int(n))
        last = int(n)
        left, right = render_city_stereo(city.world, gt.poses[n], rig, r_img)
        f = front.process(left, right, r_img)
        for up in loc.update_frame(f.walls, f.vanishing_points, f.corners):
            matched[up.kind] += up.n_matched
            observed[up.kind] += up.n_observed
            nis[up.kind] += [mm[3] for mm in up.matches]
        e = loc.pose - gt.poses[n]
        e[2] = wrap_angle(e[2])
        P = loc.pose_cov
        nees.append(float(e @ np.linalg.solve(P, e)))
        covs.append(P)
        est[n] = loc.pose
        if on_frame is not None:
            on_frame(k, len(frames))
    # fill the estimate between frames by re-running the prediction steps' poses
    est_traj = _fill_between(loc, est, frames, odo, n_steps)
    t = gt.t_s[:n_steps]
    ref = Trajectory(t, gt.poses[:n_steps])
    sub = OdometryLog(odo.t_s[:n_steps], odo.v_mps[:n_steps], odo.omega_radps[:n_steps])
    dr = integrate_odometry(sub, mean0)
    length = float(np.hypot(*np.diff(ref.poses[:, :2], axis=0).T).sum())
    return CityRouteResult(
        ref,
        Trajectory(t, est_traj),
        dr,
        np.array(nees),
        np.array(covs),
        np.asarray(frames),
        matched,
        observed,
        {k: np.array(v) for k, v in nis.items()},
        float(ate(ref, Trajectory(t, est_traj), align=False).rmse_m),
        float(ate(ref, dr, align=False).rmse_m),
        length,
    )


def _fill_between(
    loc: RoughMapLocalizer, est: FloatArray, frames: NDArray, odo: OdometryLog, n_steps: int
) -> FloatArray:
    """Between two frames the estimate is the filtered pose at the frame dead-reckoned forward with the
    odometry (what the EKF's prediction gives)."""
    out = est.copy()
    fr = list(int(f) for f in frames) + [n_steps]
    for a, b in zip(fr[:-1], fr[1:], strict=True):
        pose = est[a].copy()
        for n in range(a, b - 1):
            dt = float(odo.t_s[n + 1] - odo.t_s[n])
            v, w = float(odo.v_mps[n]), float(odo.omega_radps[n])
            mid = pose[2] + 0.5 * w * dt
            pose = np.array(
                [
                    pose[0] + v * dt * np.cos(mid),
                    pose[1] + v * dt * np.sin(mid),
                    float(wrap_angle(pose[2] + w * dt)),
                ]
            )
            out[n + 1] = pose
    return out


# ----------------------------------------------------------------------------- Table 1
def table1_view(city: City, rig: CampusRig) -> int:
    """The route frame that best matches the paper's Table 1 view, chosen on the map (no ground truth of
    the world): one building's two walls meeting at a silhouette corner 12-45 m ahead, near the middle of
    the image, most wall length in view. Returns the index into ``city.frame_steps``."""
    loc = RoughMapLocalizer(city.rough, rig.camera)
    best, best_k = -np.inf, 0
    for k, n in enumerate(city.frame_steps):
        pose = city.ground_truth.poses[n]  # the nominal pose of the frame (a user picks a view alike)
        corners = loc.visible_corners(pose)
        if not corners:
            continue
        walls = loc.visible_walls(pose)
        for c in corners:
            dist = float(np.hypot(*(c.xy - pose[:2])))
            if not 12.0 <= dist <= 45.0:
                continue
            own = [w for w in walls if w.building == c.building]
            if len(own) < 2:
                continue
            cxy = loc._camera_xy(pose, c.xy[None])[0]
            u = -rig.camera.focal_px * cxy[1] / cxy[0]
            score = sum(min(w.length_m, 40.0) for w in own) - 0.05 * abs(u) - 0.3 * abs(dist - 25.0)
            if score > best:
                best, best_k = score, k
    if not np.isfinite(best):
        raise ConfigError("no view of a building corner with two walls along this route (Table 1)")
    return best_k


@dataclass(frozen=True)
class Table1Run:
    stds: FloatArray  # (5, 3): std (m, m, deg) after each row
    errors: FloatArray  # (5, 3): estimate - truth (m, m, deg)
    inside_95: bool  # position in the final 95% ellipse
    inside_95_pose: bool  # pose in the final 3-D 95% ellipsoid
    matches: dict[str, tuple[int, int]]


def table1_once(
    city: City,
    rig: CampusRig,
    calib: CityCalibration,
    frame: int,
    rng: np.random.Generator,
    *,
    jitter: bool = True,
) -> Table1Run:
    """One start of the Table 1 scenario at route frame ``frame`` (jittered 1 m / 3 deg)."""
    r_j, r_img, r_prior = rng.spawn(3)
    true = city.ground_truth.poses[city.frame_steps[frame]].copy()
    if jitter:
        true = true + np.array([r_j.normal(0, 1.0), r_j.normal(0, 1.0), np.deg2rad(r_j.normal(0, 3.0))])
    left, right = render_city_stereo(city.world, true, rig, r_img)
    f = city_frontend(rig).process(left, right, r_img)
    P0 = np.diag([PAPER_PRIOR_STD[0] ** 2, PAPER_PRIOR_STD[1] ** 2, np.deg2rad(PAPER_PRIOR_STD[2]) ** 2])
    mean0 = r_prior.multivariate_normal(true, P0)
    loc = calib.localizer(city.rough, rig)
    loc.start(mean0, P0, TABLE1_LABELS[0])
    vps = sorted(f.vanishing_points, key=lambda v: -(v.segment.u1 - v.segment.u0))[:2]
    matches = loc.fuse_in_rows(f.walls, vps, f.corners, TABLE1_LABELS[1:])
    stds = np.array([[r.std[0], r.std[1], np.rad2deg(r.std[2])] for r in loc.history])
    errs = []
    for r in loc.history:
        e = r.mean - true
        errs.append([e[0], e[1], np.rad2deg(wrap_angle(e[2]))])
    e = loc.pose - true
    e[2] = wrap_angle(e[2])
    P = loc.pose_cov
    return Table1Run(
        stds,
        np.array(errs),
        bool(e[:2] @ np.linalg.solve(P[:2, :2], e[:2]) <= CHI2_95[2]),
        bool(e @ np.linalg.solve(P, e) <= CHI2_95[3]),
        matches,
    )


def table1_summary(runs: list[Table1Run]) -> dict[str, Any]:
    """Per row: the mean std over the starts (and its median), how often each row narrowed each std, the
    share of starts with the truth inside the final 95% ellipse."""
    stds = np.array([r.stds for r in runs])  # (N, 5, 3)
    mean = stds.mean(axis=0)
    rows = []
    for i, label in enumerate(TABLE1_LABELS):
        row: dict[str, Any] = {
            "feature": label,
            "x_std_m": float(mean[i, 0]),
            "y_std_m": float(mean[i, 1]),
            "theta_std_deg": float(mean[i, 2]),
            "median_std_m_m_deg": np.median(stds[:, i], axis=0).tolist(),
        }
        if i:
            drop = 1.0 - mean[i] / np.maximum(mean[i - 1], 1e-12)
            row["narrowing_vs_previous_row"] = drop.tolist()
            row["narrows"] = bool(np.any(drop >= NARROWING_FRACTION))
        rows.append(row)
    vp_drop = 1.0 - mean[3] / np.maximum(mean[1], 1e-12)
    corner_drop = 1.0 - mean[4] / np.maximum(mean[3], 1e-12)
    final = mean[-1]
    counts = {
        k: [int(sum(r.matches[k][0] for r in runs)), int(sum(r.matches[k][1] for r in runs))]
        for k in runs[0].matches
    }
    return {
        "table1": rows,
        "final_std_m_m_deg": final.tolist(),
        "paper_final_std_m_m_deg": list(PAPER_FINAL_STD),
        "final_std_at_or_below_paper": bool(np.all(final <= np.array(PAPER_FINAL_STD))),
        "vanishing_points_narrow": bool(np.any(vp_drop >= NARROWING_FRACTION)),
        "corner_narrows": bool(np.any(corner_drop >= NARROWING_FRACTION)),
        "inside_95_pct": 100.0 * float(np.mean([r.inside_95 for r in runs])),
        "inside_95_pose_pct": 100.0 * float(np.mean([r.inside_95_pose for r in runs])),
        "table1_starts": len(runs),
        "table1_matched_observed": counts,
        "table1_final_error_median_m": float(
            np.median(np.hypot(*np.array([r.errors[-1, :2] for r in runs]).T))
        ),
    }


# ----------------------------------------------------------------------------- global start
@dataclass(frozen=True)
class GlobalRun:
    success: bool
    converged: bool
    frames_to_converge: int
    distance_to_converge_m: float
    final_error_m: float
    final_error_deg: float
    handover_error_m: float = float("nan")
    handover_error_deg: float = float("nan")


GLOBAL_MAX_FRAMES, GLOBAL_TRACK_FRAMES = 50, 5
"""Frames the particles of a global start may take to converge (250 m at 5 m per frame), and frames the
EKF then tracks before the start is judged."""

HANDOVER_CORNER_STD_M = 1.0
"""The EKF a global start hands over to fuses corners only once its position std is below this
(:class:`~visnav.localization.localizer.RoughMapLocalizer` ``corner_max_position_std_m``; chosen on
Karlsruhe, 50 starts of seed 1: success 0.60 at 1.0 and at 0.5 m, see ``docs/evaluation.md``)."""


def global_once(
    city: City,
    rig: CampusRig,
    calib: CityCalibration,
    start_frame: int,
    rng: np.random.Generator,
    *,
    radius_m: float = 50.0,
    max_frames: int = GLOBAL_MAX_FRAMES,
    track_frames: int = GLOBAL_TRACK_FRAMES,
    **filter_options: Any,
) -> GlobalRun:
    """From a prior mean 50 m off (uniform in the disc) and any heading: particles until they converge,
    then the EKF for ``track_frames``. Success: final error below 3 m and 5 deg. ``filter_options``
    (``n_particles``, ``pf_options``) go to :func:`replay_global_start`."""
    r_off, r_pf, r_img = rng.spawn(3)
    start = global_start_frames(
        city, rig, start_frame, r_off, r_img, radius_m=radius_m, n_frames=max_frames + track_frames
    )
    return replay_global_start(
        city, rig, calib, {**start, "pf_rng_state": r_pf.bit_generator.state}, radius_m=radius_m,
        max_frames=max_frames, track_frames=track_frames, **filter_options,
    )


def global_start_frames(
    city: City,
    rig: CampusRig,
    start_frame: int,
    r_off: np.random.Generator,
    r_img: np.random.Generator,
    *,
    radius_m: float = 50.0,
    n_frames: int = 30,
) -> dict[str, Any]:
    """What one global start sees: the prior's centre (``radius_m`` off the truth, uniform in the disc)
    and, lazily (``steps``: a generator, rendered only as far as the filter asks), per frame the odometry
    increment, the front end's output and, for the evaluation only, the true pose and distance driven."""
    gt, odo, frames = city.ground_truth, city.odometry, city.frame_steps
    n0 = int(frames[start_frame])
    r = radius_m * np.sqrt(r_off.random())
    a = r_off.uniform(-np.pi, np.pi)
    centre = gt.poses[n0, :2] + r * np.array([np.cos(a), np.sin(a)])

    def steps():
        front = city_frontend(rig)
        last = n0
        for n in frames[start_frame : start_frame + n_frames]:
            n = int(n)
            left, right = render_city_stereo(city.world, gt.poses[n], rig, r_img)
            f = front.process(left, right, r_img)
            yield {
                "odometry_span": (last, n), "increment": _increment(odo, last, n), "walls": f.walls,
                "vanishing_points": f.vanishing_points, "corners": f.corners,
                "skyline_v": f.skyline.skyline_v.astype(np.float32), "truth": gt.poses[n].copy(),
                "distance_m": float(np.hypot(*np.diff(gt.poses[n0 : n + 1, :2], axis=0).T).sum()),
            }
            last = n

    return {"centre": centre, "steps": steps()}


def replay_global_start(
    city: City,
    rig: CampusRig,
    calib: CityCalibration,
    start: dict[str, Any],
    *,
    radius_m: float = 50.0,
    max_frames: int = GLOBAL_MAX_FRAMES,
    track_frames: int = GLOBAL_TRACK_FRAMES,
    n_particles: int = 3000,
    pf_options: dict[str, Any] | None = None,
    ekf_options: dict[str, Any] | None = None,
) -> GlobalRun:
    """The particle filter and the EKF it hands over to, on the frames of :func:`global_start_frames`
    (``start``: its dict plus ``pf_rng_state``, the particle filter's generator state), recorded or
    live; the truth of each step enters only the result's errors."""
    r_pf = np.random.default_rng()
    r_pf.bit_generator.state = start["pf_rng_state"]
    odo = city.odometry
    pf = GlobalStart(
        city.rough,
        rig.camera,
        n_particles=n_particles,
        distance_std_m_per_sqrt_m=calib.distance_std_m_per_sqrt_m,
        yaw_std_rad_per_sqrt_m=calib.yaw_std_rad_per_sqrt_m,
        camera_height_m=rig.camera_height_m,
        **(pf_options or {}),
    )
    pf.start(start["centre"], radius_m * 1.2, r_pf)
    loc = None
    conv_k, conv_d = -1, float("nan")
    tracked = 0
    truth = None
    for k, step in enumerate(start["steps"]):
        truth = step["truth"]
        if loc is None:
            pf.predict(*step["increment"], r_pf)
            pf.update(step["walls"], step.get("skyline_v"))
            est = pf.estimate()
            if est.converged or k == max_frames - 1:
                if not est.converged:
                    break
                conv_k, conv_d = k, step["distance_m"]
                e0 = est.mean - truth
                handover = float(np.hypot(*e0[:2])), float(abs(np.rad2deg(wrap_angle(e0[2]))))
                cov = pf.handover_covariance(est.cov)
                options = {"corner_max_position_std_m": HANDOVER_CORNER_STD_M} | (ekf_options or {})
                loc = calib.localizer(city.rough, rig, **options)
                loc.start(est.mean, cov)
                loc.update_frame(step["walls"], step["vanishing_points"], step["corners"])
        else:
            _predict(loc, odo, *step["odometry_span"])
            loc.update_frame(step["walls"], step["vanishing_points"], step["corners"])
            tracked += 1
            if tracked >= track_frames:
                break
    if truth is None:
        raise ConfigError("a global start needs at least one frame")
    pose = pf.estimate().mean if loc is None else loc.pose
    e = pose - truth
    err_m, err_deg = float(np.hypot(*e[:2])), float(abs(np.rad2deg(wrap_angle(e[2]))))
    if loc is None:
        return GlobalRun(False, False, -1, float("nan"), err_m, err_deg)
    return GlobalRun(err_m < 3.0 and err_deg < 5.0, True, conv_k + 1, conv_d, err_m, err_deg, *handover)


def _increment(odo: OdometryLog, a: int, b: int) -> tuple[float, float]:
    """Odometry ``(ds, dtheta)`` from step ``a`` to ``b`` in the robot frame at ``a`` (the along-track
    distance and the heading change; the particle step treats it as one arc)."""
    if b <= a:
        return 0.0, 0.0
    dt = np.diff(odo.t_s[a : b + 1])
    ds = float(np.sum(odo.v_mps[a:b] * dt))
    dth = float(np.sum(odo.omega_radps[a:b] * dt))
    return ds, dth


def global_summary(runs: list[GlobalRun]) -> dict[str, Any]:
    conv = [r for r in runs if r.converged]
    return {
        "global_init_success_rate": float(np.mean([r.success for r in runs])),
        "global_init_starts": len(runs),
        "global_init_converged_rate": float(np.mean([r.converged for r in runs])),
        "global_init_frames_to_converge_median": float(np.median([r.frames_to_converge for r in conv]))
        if conv
        else float("nan"),
        "global_init_distance_to_converge_m_median": float(
            np.median([r.distance_to_converge_m for r in conv])
        )
        if conv
        else float("nan"),
        "global_init_final_error_m_median": float(np.median([r.final_error_m for r in runs])),
    }


# ----------------------------------------------------------------------------- metrics
def route_metrics(res: CityRouteResult) -> dict[str, Any]:
    """ATE against dead reckoning, and the NEES with Bar-Shalom's bands (one run: the per-frame band is
    the one-sample chi-square(3) band; the time average has its own band chi2(3 T)/T)."""
    from visnav.pipelines.localize import nis_summary

    ct = consistency_test(res.frame_nees[None, :], dof=3)
    return {
        "ate_rmse_m": res.ate_rmse_m,
        "ate_rmse_odometry_m": res.ate_rmse_odometry_m,
        "ate_ratio_to_dead_reckoning": res.ate_rmse_m / max(res.ate_rmse_odometry_m, 1e-12),
        "route_length_m": res.length_m,
        "route_frames": int(res.frame_nees.size),
        "nees": ct.summary(),
        "nees_time_average": ct.time_average,
        "nees_time_average_band": list(ct.time_average_band),
        "nees_fraction_of_frames_in_one_run_band": ct.fraction_inside,
        "route_matched": res.matched,
        "route_observed": res.observed,
        **nis_summary(res.nis),
    }


def asdict_calib(c: CityCalibration) -> dict[str, Any]:
    return asdict(c)


# ----------------------------------------------------------------------------- run folder
def _city_from_task(task: dict[str, Any]) -> tuple[RoughMap, City, CampusRig]:
    rough = load_map(task["map"])
    wp = None if task.get("route") is None else read_route(task["route"])
    city = build_city(
        rough,
        np.random.default_rng([task["seed"], 0]),
        waypoints=wp,
        frame_every_m=task.get("frame_every_m", 5.0),
    )
    return rough, city, make_rig(task["rig"])


def table1_task(task: dict[str, Any]) -> Table1Run:
    """One Table 1 start (module-level, for :func:`visnav.pipelines.runner.run_many`)."""
    _, city, rig = _city_from_task(task)
    frame = table1_view(city, rig)
    return table1_once(
        city, rig, CityCalibration.load(), frame, np.random.default_rng([task["seed"], 1, task["k"]])
    )


def global_task(task: dict[str, Any]) -> GlobalRun:
    """One global start at a random route frame."""
    _, city, rig = _city_from_task(task)
    rng = np.random.default_rng([task["seed"], 2, task["k"]])
    start = global_start_frame(rng, len(city.frame_steps))
    return global_once(city, rig, CityCalibration.load(), start, rng, n_particles=task.get("particles", 2000))


def global_start_frame(
    rng: np.random.Generator,
    n_frames: int,
    max_frames: int = GLOBAL_MAX_FRAMES,
    track_frames: int = GLOBAL_TRACK_FRAMES,
) -> int:
    """A route frame to start from that leaves the filter its ``max_frames`` and the EKF its
    ``track_frames`` before the route ends (the route's first frame when it is shorter)."""
    return int(rng.integers(0, max(1, n_frames - max_frames - track_frames)))


def run_city(
    folder: Path,
    map_path: Path,
    *,
    route: Path | None = None,
    seed: int = 0,
    rig_name: str = "paper-small",
    n_starts: int = 50,
    n_global: int = 50,
    max_frames: int | None = None,
    frame_every_m: float = 5.0,
    jobs: int = 1,
    on_stage: StageCallback = ignore_stage,
) -> dict[str, Any]:
    """Route, Table 1 (``n_starts`` starts) and global start (``n_global``) in the city of ``map_path``;
    writes trajectories, plots, ``metrics.json`` and ``report.html`` into ``folder``."""
    from visnav.eval import Report
    from visnav.eval.tum import write_tum
    from visnav.io import save_json
    from visnav.pipelines.runner import run_many

    task = {
        "map": str(map_path),
        "route": None if route is None else str(route),
        "seed": seed,
        "rig": rig_name,
        "frame_every_m": frame_every_m,
    }
    on_stage("building the city (true world from the map)")
    rough, city, rig = _city_from_task(task)
    calib = CityCalibration.load()
    plot_map(folder / "map.png", rough, title=f"{rough.name}: map and route", route_xy=city.waypoints)
    on_stage(f"route: {len(city.frame_steps) if max_frames is None else max_frames} stereo frames")
    rr = city_route(city, rig, calib, np.random.default_rng([seed, 3]), max_frames=max_frames)
    write_tum(folder / "trajectory_gt.tum", rr.ground_truth)
    write_tum(folder / "trajectory_est.tum", rr.estimate)
    write_tum(folder / "trajectory_odom.tum", rr.dead_reckoning)
    plot_city_route(folder / "route.png", rough, rr)
    metrics: dict[str, Any] = {
        "seed": seed,
        "map": str(map_path),
        "rig": rig_name,
        "calibration": asdict(calib),
        "map_error_model": asdict(city.world.error_model),
        "world_buildings": city.world.n_buildings,
        "map_buildings": len(rough.buildings),
        "attribution": rough.attribution,
    }
    metrics.update(route_metrics(rr))
    save_json(folder / "metrics.json", metrics)  # each stage's figures are kept as soon as they exist
    if n_starts > 0:
        on_stage(f"Table 1: {n_starts} starts from the paper's prior")
        runs = run_many(table1_task, [{**task, "k": k} for k in range(n_starts)], workers=jobs)
        metrics.update(table1_summary(runs))
        save_json(folder / "metrics.json", metrics)
    if n_global > 0:
        on_stage(f"global start: {n_global} starts 50 m / 180 deg off")
        g = run_many(global_task, [{**task, "k": k} for k in range(n_global)], workers=jobs)
        metrics.update(global_summary(g))
        metrics["global_init_runs"] = [asdict(r) for r in g]
    on_stage("writing metrics and report")
    save_json(folder / "metrics.json", metrics)
    report = Report(f"visnav localize: rough-map localisation in {rough.name}")
    sec = report.add_section(
        "City from a real map",
        f"{rough.attribution}. The true world is the map with "
        "drawn map errors, occluders and unmapped buildings; the filter is not told them.",
    )
    sec.add_headline(
        "route ATE RMSE [m]",
        metrics["ate_rmse_m"],
        baseline=metrics["ate_rmse_odometry_m"],
        target="<= 0.25 x dead reckoning",
    )
    sec.add_headline(
        "route NEES, time average (3 dof)",
        metrics["nees_time_average"],
        band=metrics["nees_time_average_band"],
        lower_is_better=False,
    )
    if "inside_95_pct" in metrics:
        sec.add_headline(
            "Table 1: truth inside 95% ellipse [%]",
            metrics["inside_95_pct"],
            band=(90.0, 98.0),
            lower_is_better=False,
        )
    if "global_init_success_rate" in metrics:
        sec.add_headline(
            "global start success rate",
            metrics["global_init_success_rate"],
            target=">= 0.9",
            lower_is_better=False,
        )
    if "table1" in metrics:
        sec.add_table(
            ["feature", "x std (m)", "y std (m)", "theta std (deg)"],
            [[r["feature"], r["x_std_m"], r["y_std_m"], r["theta_std_deg"]] for r in metrics["table1"]],
            caption=f"Table 1: mean std over {n_starts} starts",
        )
    sec.add_image("map.png", "Map and route")
    sec.add_image("route.png", "Route: ground truth, EKF, dead reckoning")
    sec.add_metrics({k: v for k, v in metrics.items() if k not in ("table1", "nees")})
    report.write(folder / "report.html")
    return metrics


def plot_city_route(path: Path, rough: RoughMap, res: CityRouteResult) -> Path:
    from matplotlib.figure import Figure

    from visnav.eval.plots import covariance_ellipse, save_figure

    fig = Figure(figsize=(8, 8))
    ax = fig.add_subplot()
    draw_map(ax, rough)
    for label, tr, col in (
        ("ground truth", res.ground_truth, "k"),
        ("EKF (rough map + stereo)", res.estimate, "tab:blue"),
        ("dead reckoning", res.dead_reckoning, "tab:red"),
    ):
        ax.plot(tr.xy[:, 0], tr.xy[:, 1], color=col, lw=1.2, label=label)
    for k in range(0, len(res.frame_steps), 5):
        ell = covariance_ellipse(res.estimate.xy[res.frame_steps[k]], res.frame_covs[k][:2, :2])
        ax.plot(ell[:, 0], ell[:, 1], color="tab:blue", lw=0.6, alpha=0.7)
    xy = np.vstack([res.ground_truth.xy, res.dead_reckoning.xy])
    ax.set_xlim(xy[:, 0].min() - 30, xy[:, 0].max() + 30)
    ax.set_ylim(xy[:, 1].min() - 30, xy[:, 1].max() + 30)
    ax.set_aspect("equal", adjustable="datalim")
    ax.legend(loc="upper left", fontsize="small")
    ax.set_title(
        f"Route {res.length_m:.0f} m: ATE {res.ate_rmse_m:.2f} m (dead reckoning "
        f"{res.ate_rmse_odometry_m:.2f} m); 95% ellipses every 5th frame"
    )
    return save_figure(path, fig)
