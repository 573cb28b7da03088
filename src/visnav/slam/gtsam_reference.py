"""Reference bearing-only SLAM by factor-graph smoothing with GTSAM (iSAM2, then an offline batch pass).

A yardstick for the EKF of the URAI 2006 paper, not a real-time method: the same inputs (odometry,
bearings to identified landmarks, the start pose), but every pose is kept and re-linearised.
GTSAM (Dellaert and Kaess, "Factor graphs for robot perception", 2017) is the ``ref`` extra and is
imported only when a run starts.

The graph
---------
* Pose nodes ``X(k)`` at every bearing time stamp and at least every ``keyframe_dt_s`` seconds.
* ``PriorFactorPose2`` on ``X(0)`` at the given start pose (sigmas ``prior_sigmas``).
* ``BetweenFactorPose2`` between consecutive nodes: the odometry integrated between their times
  (:func:`visnav.estimation.integrate_odometry`), with diagonal sigmas growing with the step
  (``sigma_xy = odo_xy_floor_m + odo_xy_per_m * |ds|``,
  ``sigma_theta = odo_theta_floor_rad + odo_theta_per_rad * |dtheta| + odo_theta_per_m * |ds|``).
* ``BearingFactor2D`` from ``X(k)`` to landmark ``L(id)`` per bearing (sigma ``sigma_bearing_rad``,
  Huber-robust with threshold ``huber_k`` sigmas against wrong identities).

Landmark initial guesses come from the data, never from ground truth: a landmark's bearings are
buffered until the rays from the current estimates of their poses intersect well (least-squares
intersection ``x = (sum P_j)^-1 sum P_j p_j`` with ``P_j = I - d_j d_j^T``; at least
``init_min_sightings`` rays from positions at least ``init_min_baseline_m`` apart, parallax seen
from the point >= ``init_min_parallax_deg``, the point in front of every pose at a depth in
``[init_min_depth_m, init_max_range_m]``, RMS ray distance <= ``init_max_rms_m``). The baseline and
depth tests reject the false intersections that rays from a robot turning on the spot produce
(MRCLAM Dataset 6 robot 2: seven landmarks "found" 0.1-0.9 m from the robot without them).
A landmark also waits until its bearings *constrain* it: the largest standard deviation of the
intersection (from ``sigma_bearing_rad`` and the ray geometry, :func:`ray_relative_sigma`) at most
``init_max_relative_sigma`` of its depth. A point seen from one place only (a robot turning on the spot)
is left out of the graph, where iSAM2 would stop with ``IndeterminateSystemException``; so is a far
point seen over a short baseline whose rays are nearly parallel.
Then the landmark and *all* its buffered bearings enter the graph (no bearing is wasted by the
delayed initialisation). Should GTSAM still refuse a landmark (``IndeterminateSystemException`` naming
it, in iSAM2 or in the batch pass), the landmark and its factors are taken out, the solver is rebuilt
from the remaining factors, and the run goes on; ``GtsamBearingResult.refused`` reports it.
Buffers longer than ``init_max_buffer`` drop their oldest bearing (counted).

The incremental pass runs iSAM2 (Kaess et al., IJRR 2012) node by node; with ``batch_refine`` the
whole graph is then optimised once more by Levenberg-Marquardt from the iSAM2 estimate (the
"offline smoother").
"""

from __future__ import annotations

import math
import re
import time
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike, NDArray

from visnav.errors import ConfigError, VisnavError, check_positive
from visnav.estimation import integrate_odometry
from visnav.geometry import compose, relative
from visnav.sensors import OdometryLog, RangeBearingLog
from visnav.trajectory import Trajectory

__all__ = [
    "GtsamBearingResult",
    "GtsamBearingSlam",
    "GtsamUnavailableError",
    "ray_relative_sigma",
    "triangulate_bearings",
]


class GtsamUnavailableError(VisnavError):
    """GTSAM (the ``ref`` extra) is not installed."""


def _gtsam():
    try:
        import gtsam
    except ImportError as exc:
        raise GtsamUnavailableError(
            f"the GTSAM reference needs gtsam: pip install 'visnav[ref]' ({exc})"
        ) from None
    return gtsam


def triangulate_bearings(
    poses: ArrayLike, bearings_rad: ArrayLike
) -> tuple[NDArray[np.float64], float, float, NDArray[np.float64]]:
    """Least-squares intersection of bearing rays.

    Parameters
    ----------
    poses : array of shape (M, 3), ``T_world_robot`` rows ``[x_m, y_m, theta_rad]``.
    bearings_rad : array of shape (M,), robot frame.

    Returns
    -------
    (point (2,), parallax_rad, rms_distance_m, depths_m (M,)) where ``parallax`` is the largest angle
    the poses' positions subtend at the point (the baseline seen from the landmark; rays from one
    position give none, however much the robot turned) and ``depths`` the signed distances of the
    point along each ray.
    """
    p = np.asarray(poses, dtype=float).reshape(-1, 3)
    ang = p[:, 2] + np.asarray(bearings_rad, dtype=float).reshape(-1)
    d = np.column_stack([np.cos(ang), np.sin(ang)])  # (M, 2)
    P = np.eye(2)[None] - d[:, :, None] * d[:, None, :]  # (M, 2, 2) projectors orthogonal to the rays
    A = P.sum(axis=0)
    b = np.einsum("mij,mj->i", P, p[:, :2])
    if np.linalg.cond(A) > 1e8:
        return np.full(2, np.nan), 0.0, np.inf, np.full(p.shape[0], np.nan)
    x = np.linalg.solve(A, b)
    rel = x[None] - p[:, :2]
    depths = np.einsum("mi,mi->m", rel, d)
    perp = rel - depths[:, None] * d
    rms = float(np.sqrt(np.mean(np.sum(perp * perp, axis=1))))
    seen = np.arctan2(-rel[:, 1], -rel[:, 0])  # directions from the point to the poses
    mean_dir = np.angle(np.exp(1j * seen).mean())
    spread = np.angle(np.exp(1j * (seen - mean_dir)))
    return x, float(spread.max() - spread.min()), rms, depths


@dataclass(frozen=True)
class GtsamBearingResult:
    """What :meth:`GtsamBearingSlam.run` estimated.

    Attributes
    ----------
    trajectory : Trajectory, node poses after the final pass (batch-refined if asked), ``T_world_robot``.
    isam_trajectory : Trajectory, node poses of the incremental iSAM2 pass.
    landmarks : dict[int, ndarray of shape (2,)], landmark positions, metres.
    landmark_cov : dict[int, ndarray of shape (2, 2)], iSAM2 marginal covariances, m^2.
    n_nodes, n_bearings, n_bearings_used, n_bearings_buffered_dropped, n_bearings_never_used : int
    n_landmarks : int
    runtime_s, isam_s, batch_s : float
    refused : dict[int, str], landmarks GTSAM refused (``IndeterminateSystemException``) and why; they are
        not in ``landmarks``. n_bearings_refused : int, their bearings (factors taken out, later ones).
    """

    trajectory: Trajectory
    isam_trajectory: Trajectory
    landmarks: dict[int, NDArray[np.float64]]
    landmark_cov: dict[int, NDArray[np.float64]]
    n_nodes: int
    n_bearings: int
    n_bearings_used: int
    n_bearings_buffered_dropped: int
    n_bearings_never_used: int
    n_landmarks: int
    runtime_s: float
    isam_s: float
    batch_s: float
    config: dict[str, float | int | bool] = field(default_factory=dict)
    refused: dict[int, str] = field(default_factory=dict)
    n_bearings_refused: int = 0


@dataclass(frozen=True)
class GtsamBearingSlam:
    """Bearing-only SLAM reference with GTSAM (module notes). Configure here, call :meth:`run`."""

    keyframe_dt_s: float = 0.5
    sigma_bearing_rad: float = 0.05
    huber_k: float = 1.345
    odo_xy_per_m: float = 0.1
    odo_xy_floor_m: float = 0.005
    odo_theta_per_rad: float = 0.1
    odo_theta_per_m: float = 0.05
    odo_theta_floor_rad: float = 0.005
    prior_sigmas: tuple[float, float, float] = (1e-3, 1e-3, 1e-3)
    init_min_sightings: int = 3
    init_min_parallax_deg: float = 10.0
    init_max_range_m: float = 15.0
    init_min_depth_m: float = 0.5
    init_min_baseline_m: float = 0.3
    init_max_rms_m: float = 0.3
    init_max_buffer: int = 200
    init_max_relative_sigma: float = 0.1
    relinearize_threshold: float = 0.01
    batch_refine: bool = True

    def __post_init__(self) -> None:
        for name in ("keyframe_dt_s", "sigma_bearing_rad", "huber_k", "odo_xy_floor_m", "odo_theta_floor_rad",
                     "init_min_parallax_deg", "init_max_range_m", "init_min_depth_m", "init_min_baseline_m",
                     "init_max_rms_m", "init_max_relative_sigma", "relinearize_threshold"):
            check_positive(name, getattr(self, name))
        for name in ("odo_xy_per_m", "odo_theta_per_rad", "odo_theta_per_m"):
            if not getattr(self, name) >= 0:
                raise ConfigError(f"{name} ({getattr(self, name)!r}) must be >= 0")
        for s in self.prior_sigmas:
            check_positive("prior_sigmas", s)
        if self.init_min_sightings < 2 or self.init_max_buffer < self.init_min_sightings:
            raise ConfigError(
                f"init_min_sightings ({self.init_min_sightings}) must be >= 2 and <= init_max_buffer "
                f"({self.init_max_buffer})"
            )

    # ----------------------------------------------------------------------------- graph pieces
    def node_times(self, odometry: OdometryLog, bearings: RangeBearingLog, t_start_s: float) -> NDArray:
        """Node times: every bearing time in the odometry span and a grid every ``keyframe_dt_s``."""
        t_end = float(odometry.t_s[-1])
        grid = np.arange(t_start_s, t_end, self.keyframe_dt_s)
        tm = bearings.t_s[(bearings.t_s >= t_start_s) & (bearings.t_s <= t_end)]
        return np.unique(np.concatenate([grid, tm, [t_end]]))

    def odometry_sigmas(self, step: NDArray[np.float64]) -> NDArray[np.float64]:
        """Diagonal sigmas (N, 3) of ``BetweenFactorPose2`` for relative steps (N, 3)."""
        ds = np.hypot(step[:, 0], step[:, 1])
        sxy = self.odo_xy_floor_m + self.odo_xy_per_m * ds
        sth = self.odo_theta_floor_rad + self.odo_theta_per_rad * np.abs(step[:, 2])
        sth = sth + self.odo_theta_per_m * ds
        return np.column_stack([sxy, sxy, sth])

    # ----------------------------------------------------------------------------- inference
    def run(
        self,
        odometry: OdometryLog,
        bearings: RangeBearingLog,
        start_pose: ArrayLike,
        *,
        t_start_s: float | None = None,
    ) -> GtsamBearingResult:
        """Estimate the trajectory and the landmarks.

        Parameters
        ----------
        odometry : OdometryLog
            Body-frame velocities.
        bearings : RangeBearingLog
            ``subject`` = landmark id, ``bearing_rad`` robot frame; ``range_m`` is ignored.
        start_pose : array of shape (3,)
            ``T_world_robot`` at ``t_start_s`` (defines the map frame).
        t_start_s : float, optional
            Start time (default: the first odometry time).

        A landmark GTSAM refuses anyway (``IndeterminateSystemException`` naming it, in iSAM2 or in the
        batch pass) is taken out of the graph with all its bearings, the solver rebuilt from the rest,
        and the landmark reported in ``refused`` with GTSAM's reason; its later bearings are counted in
        ``n_bearings_refused``. Any other GTSAM error propagates.
        """
        gtsam = _gtsam()
        from gtsam.symbol_shorthand import L, X

        t_wall = time.perf_counter()
        t0 = float(odometry.t_s[0]) if t_start_s is None else float(t_start_s)
        if not odometry.t_s[0] <= t0 < odometry.t_s[-1]:
            raise ConfigError(
                f"t_start_s ({t0}) must lie in the odometry span [{odometry.t_s[0]}, {odometry.t_s[-1]})"
            )
        start = np.asarray(start_pose, dtype=float).reshape(3)
        if not np.all(np.isfinite(start)):
            raise ConfigError(f"start_pose ({start_pose!r}) must be finite")
        t_nodes = self.node_times(odometry, bearings, t0)
        dead = integrate_odometry(odometry).interpolate(t_nodes).poses  # (N, 3), any frame
        steps = relative(dead[:-1], dead[1:])  # (N-1, 3)
        sig = self.odometry_sigmas(steps)
        node_of = np.searchsorted(t_nodes, bearings.t_s)  # bearing -> node with the same time
        in_span = (bearings.t_s >= t0) & (bearings.t_s <= t_nodes[-1])
        order = np.flatnonzero(in_span)
        by_node: dict[int, list[int]] = {}
        for i in order.tolist():
            by_node.setdefault(int(node_of[i]), []).append(i)

        st = _RunState(gtsam, self, L, X, start, t_nodes.size)
        for k in range(t_nodes.size):
            if k > 0:
                st.add(gtsam.BetweenFactorPose2(
                    X(k - 1), X(k), gtsam.Pose2(*steps[k - 1]), gtsam.noiseModel.Diagonal.Sigmas(sig[k - 1])
                ), None)
                st.insert(X(k), gtsam.Pose2(*compose(st.current, steps[k - 1])))
            touched = []
            for i in by_node.get(k, []):
                lm = int(bearings.subject[i])
                z = float(bearings.bearing_rad[i])
                if lm in st.refused:
                    st.n_refused += 1
                elif lm in st.initialised:
                    st.add(self._bearing(st, k, lm, z), lm)
                    st.n_used += 1
                else:
                    buf = st.buffers.setdefault(lm, [])
                    buf.append((k, z))
                    if len(buf) > self.init_max_buffer:
                        buf.pop(0)
                        st.n_dropped += 1
                    touched.append(lm)
            st.update()
            p = st.isam.calculateEstimatePose2(X(k))
            st.current = np.array([p.x(), p.y(), p.theta()])
            for lm in dict.fromkeys(touched):
                self._try_init(st, lm)
        st.update()
        isam_s = time.perf_counter() - t_wall
        estimate = st.isam.calculateEstimate()
        isam_poses = _poses(estimate, X, t_nodes.size)
        cov = {}
        for lm in sorted(st.initialised):
            try:
                cov[lm] = np.asarray(st.isam.marginalCovariance(L(lm)), dtype=float)
            except RuntimeError:  # pragma: no cover - an ill-conditioned landmark
                cov[lm] = np.full((2, 2), np.nan)
        batch_s = 0.0
        result = estimate
        if self.batch_refine:
            tb = time.perf_counter()
            result = st.batch(estimate)
            batch_s = time.perf_counter() - tb
        poses = _poses(result, X, t_nodes.size)
        landmarks = {lm: np.asarray(result.atPoint2(L(lm)), dtype=float) for lm in sorted(st.initialised)}
        cov = {lm: c for lm, c in cov.items() if lm in st.initialised}
        n_bearings = int(order.size)
        return GtsamBearingResult(
            trajectory=Trajectory(t_nodes, poses),
            isam_trajectory=Trajectory(t_nodes, isam_poses),
            landmarks=landmarks,
            landmark_cov=cov,
            n_nodes=int(t_nodes.size),
            n_bearings=n_bearings,
            n_bearings_used=st.n_used,
            n_bearings_buffered_dropped=st.n_dropped,
            n_bearings_never_used=n_bearings - st.n_used - st.n_dropped,
            n_landmarks=len(st.initialised),
            runtime_s=time.perf_counter() - t_wall,
            isam_s=isam_s,
            batch_s=batch_s,
            config={k: getattr(self, k) for k in self.__dataclass_fields__ if k != "prior_sigmas"},
            refused=dict(st.refused),
            n_bearings_refused=st.n_refused,
        )

    def _try_init(self, st: _RunState, lm: int) -> None:
        """Initialise landmark ``lm`` from its buffered bearings once they constrain it (module notes)."""
        buf = st.buffers[lm]
        if len(buf) < self.init_min_sightings:
            return
        keys = [k for k, _ in buf]
        poses = np.array([_pose_array(st.isam.calculateEstimatePose2(st.X(k))) for k in keys])
        z = np.array([b for _, b in buf])
        x, parallax, rms, depths = triangulate_bearings(poses, z)
        ok = (
            np.all(np.isfinite(x))
            and parallax >= np.radians(self.init_min_parallax_deg)
            and rms <= self.init_max_rms_m
            and np.all(depths >= self.init_min_depth_m)
            and np.all(depths <= self.init_max_range_m)
            and np.max(np.ptp(poses[:, :2], axis=0)) >= self.init_min_baseline_m
            and ray_relative_sigma(poses, z, depths, self.sigma_bearing_rad, self.init_min_depth_m)
            <= self.init_max_relative_sigma
        )
        if not ok:
            return
        st.insert(st.L(lm), np.asarray(x, dtype=float))
        for k, b in buf:
            st.add(self._bearing(st, k, lm, b), lm)
        st.initialised.add(lm)
        st.n_used += len(buf)
        del st.buffers[lm]

    @staticmethod
    def _bearing(st: _RunState, k: int, lm: int, z: float) -> object:
        return st.gtsam.BearingFactor2D(st.X(k), st.L(lm), st.gtsam.Rot2(z), st.bearing_noise)


def ray_relative_sigma(
    poses: ArrayLike, bearings_rad: ArrayLike, depths_m: ArrayLike, sigma_rad: float, min_depth_m: float
) -> float:
    """Largest standard deviation of a ray intersection over its median depth (how well rays fix a point).

    Each ray constrains the point across itself with information ``P_j / (sigma d_j)^2``
    (``P_j = I - u_j u_j^T``, ``d_j`` the depth along it, at least ``min_depth_m``):
    ``cov = (sum_j P_j / (sigma d_j)^2)^-1``. Infinite when the rays are parallel (seen from one place).
    """
    p = np.asarray(poses, dtype=float).reshape(-1, 3)
    ang = p[:, 2] + np.asarray(bearings_rad, dtype=float).reshape(-1)
    u = np.column_stack([np.cos(ang), np.sin(ang)])
    d = np.maximum(np.abs(np.asarray(depths_m, dtype=float)), min_depth_m)
    P = np.eye(2)[None] - u[:, :, None] * u[:, None, :]
    info = np.einsum("mij,m->ij", P, 1.0 / (sigma_rad * d) ** 2)
    eig = np.linalg.eigvalsh(info)
    if not eig[0] > 1e-12 * max(eig[-1], 1e-300):
        return math.inf
    return float(np.sqrt(1.0 / eig[0]) / np.median(d))


_INDETERMINATE = re.compile(r"near variable\s+(\d+)")


class _RunState:
    """The growing graph of one :meth:`GtsamBearingSlam.run`: iSAM2, every factor added (with the landmark
    it involves), every initial value, and what GTSAM refused."""

    def __init__(self, gtsam, slam: GtsamBearingSlam, L, X, start: NDArray[np.float64], n_nodes: int) -> None:
        self.gtsam, self.slam, self.L, self.X = gtsam, slam, L, X
        self.bearing_noise = gtsam.noiseModel.Robust.Create(
            gtsam.noiseModel.mEstimator.Huber.Create(slam.huber_k),
            gtsam.noiseModel.Isotropic.Sigma(1, slam.sigma_bearing_rad),
        )
        params = gtsam.ISAM2Params()
        params.setRelinearizeThreshold(slam.relinearize_threshold)
        self.params = params
        self.isam = gtsam.ISAM2(params)
        self.factors: list[tuple[object, int | None]] = []  # every factor and its landmark (None: poses)
        self.new_factors: list[object] = []
        self.values = gtsam.Values()  # every initial value (replaced by estimates on a rebuild)
        self.new_values = gtsam.Values()
        self.buffers: dict[int, list[tuple[int, float]]] = {}
        self.initialised: set[int] = set()
        self.refused: dict[int, str] = {}
        self.n_used = self.n_dropped = self.n_refused = 0
        prior = gtsam.noiseModel.Diagonal.Sigmas(np.asarray(slam.prior_sigmas, dtype=float))
        self.add(gtsam.PriorFactorPose2(X(0), gtsam.Pose2(*start), prior), None)
        self.insert(X(0), gtsam.Pose2(*start))
        self.current = start.copy()

    def add(self, factor: object, landmark: int | None) -> None:
        self.factors.append((factor, landmark))
        self.new_factors.append(factor)

    def insert(self, key: int, value: object) -> None:
        self.values.insert(key, value)
        self.new_values.insert(key, value)

    def update(self) -> None:
        """Give iSAM2 the new factors and values; a landmark it refuses is taken out (class notes)."""
        graph = self.gtsam.NonlinearFactorGraph()
        for f in self.new_factors:
            graph.add(f)
        try:
            self.isam.update(graph, self.new_values)
        except RuntimeError as exc:
            self._refuse(exc)
            self._rebuild()
        self.new_factors = []
        self.new_values = self.gtsam.Values()

    def batch(self, initial: object) -> object:
        """Levenberg-Marquardt over the whole graph from ``initial``; a refused landmark is taken out, and
        the solve retried."""
        gtsam = self.gtsam
        lm_params = gtsam.LevenbergMarquardtParams()
        lm_params.setMaxIterations(50)
        while True:
            graph = gtsam.NonlinearFactorGraph()
            for f, lm in self.factors:
                if lm is None or lm in self.initialised:
                    graph.add(f)
            values = gtsam.Values()
            for key in initial.keys():
                if not self._refused_key(key):
                    values.insert(key, initial.atPose2(key) if self._is_pose(key) else initial.atPoint2(key))
            try:
                return gtsam.LevenbergMarquardtOptimizer(graph, values, lm_params).optimize()
            except RuntimeError as exc:
                self._refuse(exc)

    # -- internals
    def _is_pose(self, key: int) -> bool:
        return chr(self.gtsam.Symbol(key).chr()) == "x"

    def _refused_key(self, key: int) -> bool:
        sym = self.gtsam.Symbol(key)
        return chr(sym.chr()) == "l" and int(sym.index()) in self.refused

    def _refuse(self, exc: RuntimeError) -> None:
        """Mark the landmark GTSAM names in ``exc`` as refused; re-raise what is not such a refusal."""
        match = _INDETERMINATE.search(str(exc))
        if match is None:
            raise exc
        sym = self.gtsam.Symbol(int(match.group(1)))
        lm = int(sym.index())
        if chr(sym.chr()) != "l" or lm not in self.initialised:
            raise exc  # a pose: the odometry chain itself is broken, nothing to take out
        self.initialised.discard(lm)
        self.refused[lm] = "IndeterminateSystemException: the bearings do not determine the landmark"
        self.n_used -= sum(1 for _, f_lm in self.factors if f_lm == lm)
        self.n_refused += sum(1 for _, f_lm in self.factors if f_lm == lm)

    def _rebuild(self) -> None:
        """A fresh iSAM2 over every factor not involving a refused landmark, from the last estimate where
        there is one (the initial values elsewhere)."""
        gtsam = self.gtsam
        graph = gtsam.NonlinearFactorGraph()
        for f, lm in self.factors:
            if lm is None or lm in self.initialised:
                graph.add(f)
        try:
            last = self.isam.calculateEstimate()
        except RuntimeError:
            last = gtsam.Values()
        values = gtsam.Values()
        for key in self.values.keys():
            if self._refused_key(key):
                continue
            src = last if last.exists(key) else self.values
            values.insert(key, src.atPose2(key) if self._is_pose(key) else src.atPoint2(key))
        self.isam = gtsam.ISAM2(self.params)
        try:
            self.isam.update(graph, values)
        except RuntimeError as exc:  # another landmark: take it out too
            self._refuse(exc)
            self._rebuild()


def _pose_array(p: object) -> NDArray[np.float64]:
    return np.array([p.x(), p.y(), p.theta()])  # type: ignore[attr-defined]


def _poses(values: object, X: object, n: int) -> NDArray[np.float64]:
    return np.array([_pose_array(values.atPose2(X(k))) for k in range(n)])  # type: ignore[attr-defined,operator]
