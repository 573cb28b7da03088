"""EKF localisation on a rough map (paper 000-1, "Kalman Filter Framework" and "Map matching").

:class:`RoughMapLocalizer` owns a :class:`visnav.estimation.EKF` over the robot pose ``(x, y, theta)``
plus, for every building seen so far, a building-offset block ``(dx, dy, dphi)`` (the rough map's error,
prior from the map; see :mod:`visnav.localization.models`). Prediction is odometry through
:class:`visnav.estimation.UnicycleModel`. Each visual update

1. predicts the map features visible from the current estimate (walls facing the camera, inside the
   field of view and not hidden behind other buildings; silhouette corners),
2. matches every observation to the feature of smallest Mahalanobis distance
   ``nu^T S^-1 nu`` in disparity space (``S = H P H^T + R``), one-to-one, greedily in order of distance,
   within the chi-square gate; unmatched observations are dropped and counted,
3. updates the filter with each match in turn (re-linearising at the updated estimate).

That is the paper's matching (:meth:`update_walls`, :meth:`update_vanishing_points`,
:meth:`update_corners`). With a wide prior it picks the walls of the wrong building, so
:meth:`associate` / :meth:`update_frame` associate a whole frame at once: joint compatibility branch
and bound over walls and corners (Neira & Tardos 2001) with every hypothesis solved by the iterated EKF
(:mod:`visnav.localization.association`), a geometric veto (a paired wall must be in view where it was
seen, a corner must be a silhouette corner), then vanishing points from the roof edges above paired
walls; :meth:`apply` fuses the pairings of one kind by the iterated EKF.
"""

from __future__ import annotations

import copy
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any, cast

import numpy as np
from numpy.typing import ArrayLike, NDArray

from visnav.errors import ConfigError
from visnav.estimation.ekf import EKF, chi2_gate
from visnav.estimation.models import MeasurementModel, UnicycleModel
from visnav.geometry import ray_segment_intersection
from visnav.localization.association import (
    IteratedResult,
    JointHypothesis,
    LinearizedModel,
    Pairing,
    iterated_update,
    jcbb,
)
from visnav.localization.models import CornerModel, VanishingPointModel, WallModel
from visnav.maps.rough_map import MapCorner, MapWall, RoughMap
from visnav.vision.stereo import StereoCamera

FloatArray = NDArray[np.float64]

__all__ = ["FeatureUpdate", "FrameAssociation", "PoseRecord", "RoughMapLocalizer"]

KINDS = ("wall", "vanishing_point", "corner")


@dataclass(frozen=True)
class FeatureUpdate:
    """What one batch of observations of one kind did.

    ``matches`` holds ``(observation index, map feature id, building index, Mahalanobis d^2)``.
    """

    kind: str
    n_observed: int
    n_matched: int
    n_dropped: int
    matches: tuple[tuple[int, int, int, float], ...] = ()


@dataclass(frozen=True)
class PoseRecord:
    """The robot pose estimate and its covariance after a named step."""

    label: str
    mean: FloatArray
    cov: FloatArray

    @property
    def std(self) -> FloatArray:
        return np.sqrt(np.diag(self.cov))


@dataclass(frozen=True)
class FrameAssociation:
    """The joint association of one frame: per kind, one :class:`Pairing` or None per observation."""

    walls: tuple[Pairing | None, ...]
    vanishing_points: tuple[Pairing | None, ...]
    corners: tuple[Pairing | None, ...]
    hypothesis: JointHypothesis
    solution: dict[int, FloatArray] = field(default_factory=dict)  # -1: robot pose, b: building offset

    def of(self, kind: str) -> tuple[Pairing | None, ...]:
        return {"wall": self.walls, "vanishing_point": self.vanishing_points, "corner": self.corners}[kind]


_MakeModel = Callable[[FloatArray], MeasurementModel]


@dataclass
class _Candidate:
    feature_id: int
    building: int
    z: FloatArray
    make: Callable[[FloatArray], MeasurementModel]


#: The rows of the paper's Table 1 after the prior, in order (:meth:`RoughMapLocalizer.fuse_in_rows`).
TABLE1_ROW_KEYS = ("wall", "vanishing_point_1", "vanishing_point_2", "corner")


def _direction_key(w: MapWall) -> int:
    """A wall's direction modulo pi, in whole degrees (a wall and its reverse share a vanishing point)."""
    return int(round(np.rad2deg(w.theta_b_rad % np.pi))) % 180


@dataclass
class RoughMapLocalizer:
    """Pose tracking on a :class:`~visnav.maps.rough_map.RoughMap` from stereo features.

    Parameters
    ----------
    rough_map : RoughMap
    camera : StereoCamera
        The left camera sits at the robot origin looking along robot x (horizontal axis).
    motion : UnicycleModel, optional
        Odometry noise model (default ``sigma_v = 0.02 m/s + 5% |v|``, ``sigma_w = 0.01 rad/s + 5% |w|``,
        a generic guess; when the odometry's error model is known, derive Q from it with
        :class:`visnav.localization.motion.SlipOdometryModel`, as the campus route does).
    gate_probability : float, default=0.99
        Chi-square gate of the matching.
    max_range_m : float, default=80
        Features farther than this are not predicted.
    hypothesis_std_m : float, default=3
        Above this prior position std, walls are matched by hypothesis testing (see :meth:`update_walls`).
    wall_cov_scale, vp_var_scale, corner_cov_scale : float, default=1.6, 1.5, 1.1
        Calibration of the front end's covariances, measured once (not per sequence) on 4 campus laps
        of calibration seed 77 (frames every 8 m): the NIS of each observation against its true map
        feature at the true pose had 95th percentiles 1.58 (walls, 2 dof), 1.38 (vanishing points;
        mean NIS 1.71 for 1 dof) and 1.12 (corners) times the chi-square 95% quantile
        (``benchmarks/localize_calibration.py``).
    pregate_spread_m : float, default=8
        :meth:`frame_candidates` prunes candidates by a loose single-linearisation gate when
        3 std + 1 m of the position is below this (the joint search then stays small).
    max_assoc_walls, max_assoc_corners : int, default=8
        :meth:`associate` searches over at most this many walls (most inliers first) and corners
        (left to right) of a frame; the others are dropped (a city view holds many, and the joint search
        grows exponentially with them).
    max_nodes : int, default=5000
        Budget of the joint search (:func:`~visnav.localization.association.jcbb`) per frame.
    pregate_probability : float, default=1 - 1e-5
        Probability of the loose single-linearisation gate of :meth:`frame_candidates`.
    max_candidates : int or None, default=None
        Individually compatible pairings kept per observation in the joint search (None: all).
    corner_max_position_std_m : float or None, default=None
        When set, a frame's corners are left out (counted in ``dropped``) while the prior position std
        (largest axis) is above this: a corner is one column and one disparity, so from a wide prior
        it fits many map corners, and a wrong pairing pulls the pose along the wall (None: always used).
    vp_facade_tol_px : float or None, default=0.5
        A vanishing point is paired with a wall (observed under its skyline, or predicted there) only
        when the disparity just below its roof line (``disparity_px`` of the observation) is within this
        many pixels of the wall's at those columns (a predicted wall's: plus 3 std of its disparity from
        the position's uncertainty along the ray); a roof line without valid disparity below it is
        taken as farther than every wall within the disparity range (its roof line is another
        building's, seen above the wall). None, or an observation whose ``disparity_px`` is None or
        missing (not measured): columns only.
        Chosen on the tune city's Table 1 view (``docs/evaluation.md``).
    """

    rough_map: RoughMap
    camera: StereoCamera
    motion: UnicycleModel = field(
        default_factory=lambda: UnicycleModel(
            sigma_v_mps=0.02, sigma_omega_radps=0.01, alpha_v=0.05, alpha_omega=0.05
        )
    )
    gate_probability: float = 0.99
    max_range_m: float = 80.0
    hypothesis_std_m: float = 3.0
    pregate_spread_m: float = 8.0
    wall_cov_scale: float = 1.6
    vp_var_scale: float = 1.5
    corner_cov_scale: float = 1.1
    max_assoc_walls: int = 8
    max_assoc_corners: int = 8
    max_nodes: int = 5000
    pregate_probability: float = 1 - 1e-5
    max_candidates: int | None = None
    corner_max_position_std_m: float | None = None
    vp_facade_tol_px: float | None = 0.5
    ekf: EKF | None = None
    history: list[PoseRecord] = field(default_factory=list)
    dropped: dict[str, int] = field(default_factory=lambda: {"wall": 0, "vanishing_point": 0, "corner": 0})

    def __post_init__(self) -> None:
        if self.camera.width_px <= 0:
            raise ConfigError("camera.width_px must be set (the field of view decides what is visible)")
        chi2_gate(self.gate_probability, 1)  # validates the probability
        self._segments = self.rough_map.segments()
        self._centroids = np.array([b.centroid_xy for b in self.rough_map.buildings])

    # ------------------------------------------------------------------ state
    def start(self, mean: ArrayLike, cov: ArrayLike, label: str = "initial") -> None:
        """(Re)start the filter from a prior on the robot pose."""
        self.ekf = EKF(mean, cov)
        self.history = [self._record(label)]

    def _filter(self) -> EKF:
        if self.ekf is None:
            raise ConfigError("call start(mean, cov) before predicting or updating")
        return self.ekf

    @property
    def pose(self) -> FloatArray:
        return self._filter().robot_mean

    @property
    def pose_cov(self) -> FloatArray:
        return self._filter().robot_cov

    def position_std_m(self) -> float:
        """Standard deviation of the position along its least certain axis [m]."""
        return float(np.sqrt(np.linalg.eigvalsh(self.pose_cov[:2, :2]).max()))

    def _record(self, label: str) -> PoseRecord:
        ekf = self._filter()
        return PoseRecord(label, ekf.robot_mean, ekf.robot_cov)

    def mark(self, label: str) -> PoseRecord:
        """Append the current estimate to :attr:`history` under ``label``."""
        rec = self._record(label)
        self.history.append(rec)
        return rec

    def fuse_in_rows(
        self,
        walls: Sequence[Any],
        vps: Sequence[Any],
        corners: Sequence[Any],
        labels: Sequence[str],
        *,
        joint: bool = True,
    ) -> dict[str, tuple[int, int]]:
        """Table 1's order: the walls, the first and the second vanishing point (``vps[:2]``) and the
        corners of one view, fused one after the other, :attr:`history` marked after each under
        ``labels`` (four). ``joint``: associated together (:meth:`associate`) and fused from the joint
        solution; else each type matched on its own (the paper's matching). Returns ``(matched,
        observed)`` per row key (``wall``, ``vanishing_point_1``, ``vanishing_point_2``, ``corner``)."""
        if joint:
            a = self.associate(walls, vps, corners)
            steps: tuple[Callable[[], FeatureUpdate], ...] = (
                lambda: self.apply("wall", a.walls, start=a.solution),
                lambda: self.apply("vanishing_point", a.vanishing_points[:1]),
                lambda: self.apply("vanishing_point", a.vanishing_points[1:2]),
                lambda: self.apply("corner", a.corners, start=a.solution),
            )
        else:
            steps = (
                lambda: self.update_walls(walls),
                lambda: self.update_vanishing_points(vps[:1]),
                lambda: self.update_vanishing_points(vps[1:2]),
                lambda: self.update_corners(corners),
            )
        counts = {}
        for key, label, fuse in zip(TABLE1_ROW_KEYS, labels, steps, strict=True):
            up = fuse()  # each row is recorded right after its own update
            counts[key] = (up.n_matched, up.n_observed)
            self.mark(label)
        return counts

    def predict(self, v_mps: float, omega_radps: float, dt_s: float) -> None:
        self._filter().predict(self.motion, [v_mps, omega_radps], dt_s)

    # ------------------------------------------------------------------ visibility
    def _camera_xy(self, pose: FloatArray, pts: FloatArray) -> FloatArray:
        c, s = np.cos(pose[2]), np.sin(pose[2])
        d = pts - pose[:2]
        return np.column_stack([c * d[:, 0] + s * d[:, 1], -s * d[:, 0] + c * d[:, 1]])

    def _unoccluded(self, pose: FloatArray, pts: FloatArray, tol_m: float = 0.25) -> NDArray[np.bool_]:
        d = pts - pose[:2]
        dist = np.hypot(d[:, 0], d[:, 1])
        segs = self._segments
        reach = float(dist.max()) + 1.0 if dist.size else 0.0
        lo, hi = np.minimum(segs[:, :2], segs[:, 2:]), np.maximum(segs[:, :2], segs[:, 2:])
        near = np.all((hi >= pose[:2] - reach) & (lo <= pose[:2] + reach), axis=1)
        hit = ray_segment_intersection(pose[:2], np.arctan2(d[:, 1], d[:, 0]), segs[near])
        return hit >= dist - tol_m

    def _columns(self, cxy: FloatArray) -> FloatArray:
        """Image columns (principal-point relative) of camera-frame points ``cxy`` (x ahead, y left)."""
        return -self.camera.focal_px * cxy[:, 1] / np.maximum(cxy[:, 0], 1e-9)

    def _in_view(self, pose: FloatArray, pts: FloatArray) -> NDArray[np.bool_]:
        cxy = self._camera_xy(pose, pts)
        u = self.camera.cx_px + self._columns(cxy)
        rng = np.hypot(cxy[:, 0], cxy[:, 1])
        return (cxy[:, 0] > 1.0) & (u >= 0) & (u <= self.camera.width_px - 1) & (rng <= self.max_range_m)

    def _seen_points(self, pose: FloatArray, w: MapWall) -> FloatArray:
        """The points of nine sampled along wall ``w`` that are in view and not hidden from ``pose``
        (none when the wall faces away)."""
        if w.outward_normal @ (pose[:2] - w.midpoint_xy) <= 0:
            return np.empty((0, 2))
        t = np.linspace(0.05, 0.95, 9)[:, None]
        pts = w.p1_xy + t * (w.p2_xy - w.p1_xy)
        pts = pts[self._in_view(pose, pts)]
        if not len(pts):
            return pts
        return pts[self._unoccluded(pose, pts + 0.05 * w.outward_normal)]

    def visible_walls(self, pose: ArrayLike) -> list[MapWall]:
        """Walls facing the camera, at least partly in view and not hidden (sampled along the wall)."""
        p = np.asarray(pose, dtype=float)
        return [w for w in self.rough_map.walls if len(self._seen_points(p, w))]

    def visible_corners(self, pose: ArrayLike) -> list[MapCorner]:
        """Silhouette corners: convex, exactly one adjacent wall facing the camera, in view, not hidden."""
        p = np.asarray(pose, dtype=float)
        walls = self.rough_map.walls
        out = []
        for c in self.rough_map.corners:
            if not c.convex:
                continue
            facing = [walls[k].outward_normal @ (p[:2] - walls[k].midpoint_xy) > 0 for k in c.wall_ids]
            if sum(facing) != 1:
                continue
            pt = c.xy[None]
            if self._in_view(p, pt)[0] and self._unoccluded(p, pt)[0]:
                out.append(c)
        return out

    # ------------------------------------------------------------------ matching + update
    def _landmark_blocks(self, b: int) -> tuple[FloatArray, FloatArray, FloatArray]:
        """``(l, P_rl, P_ll)`` of building ``b`` (its map prior if it is not in the state yet)."""
        ekf = self._filter()
        if not ekf.has_landmark(b):
            return np.zeros(3), np.zeros((3, 3)), self.rough_map.buildings[b].pose_cov
        start = 3 + 3 * ekf.landmark_ids.index(b)
        return ekf.landmark_mean(b), ekf.robot_cross_cov()[:, start : start + 3], ekf.landmark_cov(b)

    def mahalanobis(self, z: FloatArray, model: MeasurementModel, b: int) -> float:
        """``nu^T S^-1 nu`` of measurement ``z`` predicted by ``model`` for building ``b`` (no update)."""
        ekf = self._filter()
        robot = ekf.robot_mean
        lm, P_rl, P_ll = self._landmark_blocks(b)
        try:
            H_r, H_l = model.jacobians(robot, lm)
            nu = model.residual(z, model.predict(robot, lm))
        except ValueError:
            return np.inf
        S = H_r @ ekf.robot_cov @ H_r.T + H_r @ P_rl @ H_l.T + H_l @ P_rl.T @ H_r.T + H_l @ P_ll @ H_l.T
        try:
            S = 0.5 * (S + S.T) + model.noise_cov()
            return float(nu @ np.linalg.solve(S, nu))
        except (ValueError, np.linalg.LinAlgError):
            return np.inf

    def _match_update(
        self, kind: str, n_obs: int, candidates: Sequence[Sequence[_Candidate]]
    ) -> FeatureUpdate:
        """Greedy one-to-one association in Mahalanobis distance, then sequential EKF updates."""
        ekf = self._filter()
        pose = ekf.robot_mean
        pairs: list[tuple[float, int, _Candidate]] = []
        for i, cands in enumerate(candidates):
            for cand in cands:
                model = cand.make(pose)
                d2 = self.mahalanobis(cand.z, model, cand.building)
                if d2 <= chi2_gate(self.gate_probability, model.dim):
                    pairs.append((d2, i, cand))
        pairs.sort(key=lambda t: t[0])
        used_obs: set[int] = set()
        used_feat: set[int] = set()
        matches = []
        for d2, i, cand in pairs:
            if i in used_obs or cand.feature_id in used_feat:
                continue
            used_obs.add(i)
            used_feat.add(cand.feature_id)
            b = cand.building
            if not ekf.has_landmark(b):
                ekf.add_landmark(b, np.zeros(3), self.rough_map.buildings[b].pose_cov)
            model = cand.make(ekf.robot_mean)
            try:
                res = ekf.update(cand.z, model, landmark_id=b, gate_probability=self.gate_probability)
            except (ValueError, np.linalg.LinAlgError):
                continue
            if res.accepted:
                matches.append((i, cand.feature_id, b, d2))
        n_dropped = n_obs - len(matches)
        self.dropped[kind] = self.dropped.get(kind, 0) + n_dropped
        return FeatureUpdate(kind, n_obs, len(matches), n_dropped, tuple(matches))

    def update_walls(self, walls: Sequence[Any], *, hypotheses: bool | None = False) -> FeatureUpdate:
        """Fuse wall observations (``alpha``, ``beta``, ``cov``, ``u = col - cx``; see WallObservation).

        With a wide prior (``hypotheses=True``, or ``None``: when the position std exceeds
        ``hypothesis_std_m``) nearest-
        neighbour matching is unreliable, so the best-supported wall is tried against every map wall
        that could be in view; each hypothesis is updated on a copy of the filter followed by the
        normal matching of the others, and the one with the smallest total cost (NIS of the accepted
        matches plus the gate value for every dropped observation) is kept.
        """
        cam = self.camera
        if hypotheses is None:
            hypotheses = self.position_std_m() > self.hypothesis_std_m
        cands = [self._wall_candidates(obs, self.visible_walls(self.pose)) for obs in walls]
        if not hypotheses or not walls:
            return self._match_update("wall", len(walls), cands)
        return self._hypotheses(walls, cam)

    def _wall_candidates(self, obs: Any, vis: Sequence[MapWall]) -> list[_Candidate]:
        z = np.array([obs.alpha, obs.beta], dtype=float)
        return [self._wall_candidate(w, z, np.asarray(obs.cov, dtype=float), self.camera) for w in vis]

    def _hypotheses(self, walls: Sequence[Any], cam: StereoCamera) -> FeatureUpdate:
        ekf0 = self._filter()
        pose, P = ekf0.robot_mean, ekf0.robot_cov
        k_best = int(np.argmax([getattr(w, "n_inliers", 1) for w in walls]))
        spread = 3.0 * np.sqrt(np.diag(P))
        rough = [
            w
            for w in self.rough_map.walls
            if np.hypot(*(w.midpoint_xy - pose[:2])) <= self.max_range_m + spread[:2].max()
            and w.outward_normal @ (pose[:2] - w.midpoint_xy) > -spread[:2].max()
        ]
        gate = chi2_gate(self.gate_probability, 2)
        best: tuple[float, EKF, FeatureUpdate] | None = None
        dropped0 = dict(self.dropped)
        for w in rough:
            self.ekf = copy.deepcopy(ekf0)
            cand = self._wall_candidates(walls[k_best], [w])[0]
            b = cand.building
            self.ekf.add_landmark(b, np.zeros(3), self.rough_map.buildings[b].pose_cov)
            try:
                r0 = self.ekf.update(cand.z, cand.make(self.ekf.robot_mean), landmark_id=b)
            except (ValueError, np.linalg.LinAlgError):
                continue
            others = [o for i, o in enumerate(walls) if i != k_best]
            vis = self.visible_walls(self.pose)
            up = self._match_update("wall", len(others), [self._wall_candidates(o, vis) for o in others])
            cost = r0.nis + sum(m[3] for m in up.matches) + gate * up.n_dropped
            if best is None or cost < best[0]:
                matches = ((k_best, cand.feature_id, b, r0.nis),) + tuple(
                    (i if i < k_best else i + 1, f, bb, d2) for i, f, bb, d2 in up.matches
                )
                best = (
                    cost,
                    self.ekf,
                    FeatureUpdate("wall", len(walls), up.n_matched + 1, up.n_dropped, matches),
                )
        self.dropped = dropped0
        if best is None:
            self.ekf = ekf0
            self.dropped["wall"] += len(walls)
            return FeatureUpdate("wall", len(walls), 0, len(walls))
        self.ekf = best[1]
        self.dropped["wall"] += best[2].n_dropped
        return best[2]

    def _wall_candidate(self, w: MapWall, z: FloatArray, cov: FloatArray, cam: StereoCamera) -> _Candidate:
        b = self.rough_map.buildings[w.building]
        c = self._centroids[w.building]
        n = np.array([-np.sin(w.theta_b_rad), np.cos(w.theta_b_rad)])
        rho0 = w.rho_m - float(n @ c)
        sig = float(np.sqrt(np.mean(b.sigma_vertex_m**2)))
        sig_dir = self._wall_direction_sigma(w)

        def make(pose: FloatArray) -> MeasurementModel:
            return WallModel(
                focal_px=cam.focal_px,
                baseline_m=cam.baseline_m,
                theta_b_rad=w.theta_b_rad,
                rho0_m=rho0,
                centroid_xy=c,
                cov=cov * self.wall_cov_scale,
                sigma_rho_m=sig,
                at_robot=pose,
                sigma_dir_rad=sig_dir,
                midpoint_rel_xy=w.midpoint_xy - c,
            )

        return _Candidate(w.wall_id, w.building, z, make)

    def _wall_direction_sigma(self, w: MapWall) -> float:
        """Std of a map wall's own direction from its end vertices' independent errors: the two ends'
        perpendicular errors (each ``sigma_v``) over the length, ``sqrt(2) sigma_v / L`` [rad]."""
        b = self.rough_map.buildings[w.building]
        sv = float(np.sqrt(np.mean(b.sigma_vertex_m**2)))
        return float(np.sqrt(2.0) * sv / max(w.length_m, 1.0))

    def _vp_model(self, obs: Any, w: MapWall) -> VanishingPointModel:
        """The VP model of observation ``obs`` paired with map wall ``w``: the skyline fit's variance
        (times ``vp_var_scale``) plus the map wall's own direction variance (per-vertex noise)."""
        s2 = float(obs.sigma_rad) ** 2 * self.vp_var_scale + self._wall_direction_sigma(w) ** 2
        return VanishingPointModel(sigma_rad=float(np.sqrt(s2)))

    def update_vanishing_points(self, vps: Sequence[Any]) -> FeatureUpdate:
        """Fuse vanishing points (``theta_vp_rad``, ``sigma_rad``): ``z = pi/2 + theta_b - theta_vp``."""
        vis = self.visible_walls(self.pose)
        cands = []
        for obs in vps:
            row = []
            for w in vis:
                model = self._vp_model(obs, w)
                z = VanishingPointModel.measurement(w.theta_b_rad, float(obs.theta_vp_rad))
                row.append(_Candidate(w.wall_id, w.building, z, cast(_MakeModel, lambda pose, m=model: m)))
            cands.append(row)
        return self._match_update("vanishing_point", len(vps), cands)

    def update_corners(self, corners: Sequence[Any]) -> FeatureUpdate:
        """Fuse building corners (``u_px`` column, ``d_px`` disparity, ``cov``) seen as vertical skylines."""
        cam = self.camera
        vis = self.visible_corners(self.pose)
        cands = []
        for obs in corners:
            z = np.array([obs.u_px, obs.d_px], dtype=float)
            cov = np.asarray(obs.cov, dtype=float)
            cands.append([self._corner_candidate(c, z, cov, cam) for c in vis])
        return self._match_update("corner", len(corners), cands)

    def _corner_candidate(
        self, c: MapCorner, z: FloatArray, cov: FloatArray, cam: StereoCamera
    ) -> _Candidate:
        cen = self._centroids[c.building]

        def make(pose: FloatArray) -> MeasurementModel:
            return CornerModel(
                focal_px=cam.focal_px,
                baseline_m=cam.baseline_m,
                cx_px=cam.cx_px,
                corner_rel_xy=c.xy - cen,
                centroid_xy=cen,
                cov=cov * self.corner_cov_scale,
                sigma_vertex_m=c.sigma_m,
                at_robot=pose,
            )

        return _Candidate(c.corner_id, c.building, z, make)

    # ------------------------------------------------------------------ joint association (JCBB)
    def _rough_walls(self, spread_m: float) -> list[MapWall]:
        """Map walls that could be in view from somewhere within ``spread_m`` of the estimate."""
        pose = self.pose
        out = []
        for w in self.rough_map.walls:
            d = np.hypot(*(w.midpoint_xy - pose[:2])) - 0.5 * w.length_m
            if d <= self.max_range_m + spread_m and w.outward_normal @ (pose[:2] - w.midpoint_xy) > -spread_m:
                out.append(w)
        return out

    def _spread_m(self) -> float:
        return 3.0 * self.position_std_m() + 1.0

    def frame_candidates(
        self, walls: Sequence[Any], vps: Sequence[Any], corners: Sequence[Any]
    ) -> dict[str, list[list[Pairing]]]:
        """Every map feature each observation could be, before any gating (the JCBB's search space)."""
        cam = self.camera
        spread = self._spread_m()
        rough = self._rough_walls(spread)
        out: dict[str, list[list[Pairing]]] = {k: [] for k in KINDS}
        for i, obs in enumerate(walls):
            z = np.array([obs.alpha, obs.beta], dtype=float)
            cov = np.asarray(obs.cov, dtype=float)
            row = []
            for w in rough:
                wc = self._wall_candidate(w, z, cov, cam)
                row.append(Pairing(i, wc.feature_id, wc.building, wc.z, wc.make, "wall"))
            out["wall"].append(row)
        seen: dict[tuple[int, int], MapWall] = {}
        for w in rough:  # one VP candidate per building and wall direction (mod pi)
            key = (w.building, _direction_key(w))
            if key not in seen or w.length_m > seen[key].length_m:  # the longest: the surest direction
                seen[key] = w
        for i, obs in enumerate(vps):
            row = []
            for w in seen.values():
                model = self._vp_model(obs, w)
                z = VanishingPointModel.measurement(w.theta_b_rad, float(obs.theta_vp_rad))
                make = cast(_MakeModel, lambda pose, m=model: m)
                row.append(Pairing(i, w.wall_id, w.building, z, make, "vanishing_point"))
            out["vanishing_point"].append(row)
        near = {w.building for w in rough}
        for i, obs in enumerate(corners):
            z = np.array([obs.u_px, obs.d_px], dtype=float)
            cov = np.asarray(obs.cov, dtype=float)
            row = []
            for c in self.rough_map.corners:
                if c.convex and c.building in near:
                    cc = self._corner_candidate(c, z, cov, cam)
                    row.append(Pairing(i, cc.feature_id, cc.building, cc.z, cc.make, "corner"))
            out["corner"].append(row)
        if spread < self.pregate_spread_m:  # tight prior: one linearisation is good enough to prune
            pose = self.pose
            for kind in ("wall", "corner"):
                out[kind] = [
                    [
                        p
                        for p in row
                        if self.mahalanobis(p.z, p.make(pose), p.building)
                        <= chi2_gate(self.pregate_probability, p.z.size)
                    ]
                    for row in out[kind]
                ]
        return out

    def _substate(self, buildings: Sequence[int]) -> tuple[FloatArray, FloatArray, dict[int, int]]:
        """Dense ``(x0, P0)`` of the robot and the offset blocks of ``buildings`` (map prior if new)."""
        ekf = self._filter()
        bs = sorted(set(buildings))
        n = 3 + 3 * len(bs)
        x0, P0 = np.zeros(n), np.zeros((n, n))
        full = ekf.P
        idx = [0, 1, 2]
        slots, new = {}, []
        for j, b in enumerate(bs):
            slots[b] = 3 + 3 * j
            if ekf.has_landmark(b):
                s = 3 + 3 * ekf.landmark_ids.index(b)
                idx += [s, s + 1, s + 2]
            else:
                idx += [-1, -1, -1]
                new.append(j)
        idx_a = np.array(idx)
        known = np.flatnonzero(idx_a >= 0)
        x0[known] = ekf.x[idx_a[known]]
        P0[np.ix_(known, known)] = full[np.ix_(idx_a[known], idx_a[known])]
        for j in new:
            s = 3 + 3 * j
            P0[s : s + 3, s : s + 3] = self.rough_map.buildings[bs[j]].pose_cov
        return x0, P0, slots

    def associate(
        self,
        walls: Sequence[Any],
        vps: Sequence[Any] = (),
        corners: Sequence[Any] = (),
        *,
        max_nodes: int | None = None,
    ) -> FrameAssociation:
        """Joint association of a frame; no state change.

        Walls (most inliers first) and corners are associated together by joint compatibility
        (:func:`visnav.localization.association.jcbb`), each node solved by the iterated EKF from the
        prior. A vanishing point comes from the roof edge above a wall, so it is then paired with a
        paired building's map wall of the direction of the wall observation under its skyline
        segment; with no paired wall observation under it, with a paired building's map wall that the
        joint solution's pose predicts under it (in view, not hidden); gated at the joint solution,
        nearest first.
        """
        cands = self.frame_candidates(walls, vps, corners)
        by_support = np.argsort([-getattr(w, "n_inliers", 0) for w in walls], kind="stable")
        order = [("wall", int(i)) for i in by_support[: self.max_assoc_walls]]
        order += [("corner", i) for i in range(min(len(corners), self.max_assoc_corners))]
        rows = [cands[k][i] for k, i in order]
        x0, P0, slots = self._substate([p.building for row in rows for p in row])
        obs_of = {("wall", i): o for i, o in enumerate(walls)} | {
            ("corner", i): o for i, o in enumerate(corners)
        }

        def admissible(p: Pairing, r: IteratedResult) -> bool:
            s = slots[p.building]
            return self.admissible(p, obs_of[(p.kind, p.obs)], r.x[:3], r.x[s : s + 3], r.P[:3, :3])

        hyp = jcbb(
            x0,
            P0,
            slots,
            rows,
            gate_probability=self.gate_probability,
            max_nodes=self.max_nodes if max_nodes is None else max_nodes,
            admissible=admissible,
            max_candidates=self.max_candidates,
        )
        per: dict[str, list[Pairing | None]] = {
            "wall": [None] * len(walls),
            "vanishing_point": [None] * len(vps),
            "corner": [None] * len(corners),
        }
        for (k, i), p in zip(order, hyp.pairings, strict=True):
            per[k][i] = p
        per["vanishing_point"] = self._associate_vps(vps, walls, per["wall"], cands["vanishing_point"], hyp)
        sol: dict[int, FloatArray] = {}
        if hyp.result is not None:
            sol = {b: hyp.result.x[s : s + 3].copy() for b, s in slots.items()}
            sol[-1] = hyp.result.x[:3].copy()
        return FrameAssociation(
            tuple(per["wall"]), tuple(per["vanishing_point"]), tuple(per["corner"]), hyp, sol
        )

    def _moved(self, b: int, pts: FloatArray, offset: FloatArray) -> FloatArray:
        """Map points of building ``b`` moved by its offset ``(dx, dy, dphi)`` about the centroid."""
        c = self._centroids[b]
        cr, sr = np.cos(offset[2]), np.sin(offset[2])
        return (pts - c) @ np.array([[cr, sr], [-sr, cr]]) + c + offset[:2]

    def _column_sigma(self, robot: FloatArray, P: FloatArray, pts: FloatArray) -> FloatArray:
        """Std of the image column of world points ``pts`` given the pose covariance ``P``."""
        f = self.camera.focal_px
        c, s = np.cos(robot[2]), np.sin(robot[2])
        d = pts - robot[:2]
        xc, yc = c * d[:, 0] + s * d[:, 1], -s * d[:, 0] + c * d[:, 1]
        xc = np.maximum(xc, 0.5)
        du_dxc, du_dyc = f * yc / xc**2, -f / xc
        J = np.column_stack([du_dxc * -c + du_dyc * s, du_dxc * -s + du_dyc * -c, du_dxc * yc + du_dyc * -xc])
        return np.sqrt(np.maximum(np.einsum("ij,jk,ik->i", J, P, J), 0.0))

    def admissible(
        self, p: Pairing, obs: Any, robot: FloatArray, offset: FloatArray, P: FloatArray | None = None
    ) -> bool:
        """Geometric veto of a pairing at a hypothesised pose (negative information the Mahalanobis
        test does not see): a wall must face the camera and its part in view must project onto the
        columns where the wall was observed (at least half the observed span); a corner must be a
        silhouette corner in view. The column tolerance is 20 px plus 2.5 std of the projected column
        under the pose covariance ``P``; occlusion is tested only once the position std is below 2 m.
        """
        cam, margin = self.camera, 20.0
        P = np.zeros((3, 3)) if P is None else P
        sure = bool(np.sqrt(np.linalg.eigvalsh(P[:2, :2]).max()) < 2.0)
        if p.kind == "wall":
            w = self.rough_map.walls[p.feature_id]
            ends = self._moved(w.building, np.vstack([w.p1_xy, w.p2_xy]), offset)
            normal = np.array([ends[1, 1] - ends[0, 1], ends[0, 0] - ends[1, 0]])
            normal /= np.hypot(*normal)
            if normal @ (robot[:2] - 0.5 * (ends[0] + ends[1])) <= 0:
                return False
            t = np.linspace(0.02, 0.98, 25)[:, None]
            pts = ends[0] + t * (ends[1] - ends[0])
            cxy = self._camera_xy(robot, pts)
            front = cxy[:, 0] > 0.5
            if not front.any():
                return False
            pts = pts[front]
            u = cam.cx_px - cam.focal_px * cxy[front, 1] / cxy[front, 0]
            if sure:
                vis = self._unoccluded(robot, pts + 0.05 * normal, tol_m=1.5)
                u, pts = u[vis], pts[vis]
            if u.size == 0:
                return False
            sig = self._column_sigma(robot, P, pts)
            i_lo, i_hi = int(np.argmin(u)), int(np.argmax(u))
            lo, hi = obs.u_min + cam.cx_px, obs.u_max + cam.cx_px
            overlap = min(hi, u[i_hi] + margin + 2.5 * sig[i_hi]) - max(
                lo, u[i_lo] - margin - 2.5 * sig[i_lo]
            )
            return bool(overlap >= 0.5 * max(hi - lo, 1.0))
        if p.kind == "corner":
            c = self.rough_map.corners[p.feature_id]
            walls = self.rough_map.walls
            facing = 0
            for k in c.wall_ids:
                e = self._moved(c.building, np.vstack([walls[k].p1_xy, walls[k].p2_xy]), offset)
                n = np.array([e[1, 1] - e[0, 1], e[0, 0] - e[1, 0]])
                facing += bool(n @ (robot[:2] - 0.5 * (e[0] + e[1])) > 0)
            if facing != 1:
                return False
            pt = self._moved(c.building, c.xy[None], offset)
            cxy = self._camera_xy(robot, pt)[0]
            if cxy[0] < 1.0:
                return False
            u = cam.cx_px - cam.focal_px * cxy[1] / cxy[0]
            m = margin + 2.5 * float(self._column_sigma(robot, P, pt)[0])
            if not -m <= u <= cam.width_px - 1 + m:
                return False
            return bool(not sure or self._unoccluded(robot, pt, 1.5)[0])
        return True

    def _associate_vps(
        self,
        vps: Sequence[Any],
        walls: Sequence[Any],
        wall_pairs: Sequence[Pairing | None],
        cands: Sequence[Sequence[Pairing]],
        hyp: JointHypothesis,
    ) -> list[Pairing | None]:
        paired = [p for p in wall_pairs if p is not None]
        base = [p for p in hyp.pairings if p is not None]
        buildings = {p.building for p in paired}
        walls_of = {w.wall_id: w for w in self.rough_map.walls}
        predicted: list[tuple[MapWall, tuple[float, float]]] | None = None  # computed once, if needed
        pose = hyp.result.x[:3] if hyp.result is not None else self.pose  # the joint solution's
        P_xy = hyp.result.P[:2, :2] if hyp.result is not None else self.pose_cov[:2, :2]
        out: list[Pairing | None] = []
        for i, obs in enumerate(vps):
            seg = getattr(obs, "segment", None)
            under: set[int] = set()
            if seg is not None:
                lo, hi = seg.u0 - self.camera.cx_px, seg.u1 - self.camera.cx_px
                for w_obs, p in zip(walls, wall_pairs, strict=True):
                    a_lo, a_hi = max(lo, w_obs.u_min), min(hi, w_obs.u_max)
                    if p is None or a_hi <= a_lo:
                        continue
                    u_mid = 0.5 * (a_lo + a_hi)
                    if self._facade_agrees(obs, float(w_obs.alpha + w_obs.beta * u_mid)):
                        under.add(p.feature_id)
            if under:
                dirs = {_direction_key(walls_of[f]) for f in under}
                row = [
                    c
                    for c in cands[i]
                    if c.building in buildings and _direction_key(walls_of[c.feature_id]) in dirs
                ]
            elif seg is not None and buildings:  # none below it: a paired building's wall predicted there
                if predicted is None:
                    predicted = self._predicted_columns(pose, buildings)
                keys = {
                    (w.building, _direction_key(w))
                    for w, (u_lo, u_hi) in predicted
                    if min(hi, u_hi) - max(lo, u_lo) > 0
                    and self._facade_agrees(
                        obs, *self._wall_disparity(pose, P_xy, w, 0.5 * (max(lo, u_lo) + min(hi, u_hi)))
                    )
                }
                row = [c for c in cands[i] if (c.building, _direction_key(walls_of[c.feature_id])) in keys]
            else:
                out.append(None)
                continue
            best: tuple[float, Pairing | None] = (np.inf, None)
            for c in row:
                x0, P0, slots = self._substate([p.building for p in base] + [c.building])
                r = iterated_update(x0, P0, slots, [*base, c])
                if r is None or hyp.result is None:
                    continue
                d2 = r.d2 - hyp.result.d2  # the increment of the joint distance: this VP's own NIS
                if d2 <= chi2_gate(self.gate_probability, 1) and d2 < best[0]:
                    best = (d2, c)
            out.append(best[1])
        return out

    def _facade_agrees(self, obs: Any, wall_disparity_px: float, sigma_px: float = 0.0) -> bool:
        """Whether the roof line of vanishing point ``obs`` can be the top of a wall at that disparity,
        known to ``sigma_px`` (a predicted wall's: from the pose's uncertainty): within
        :attr:`vp_facade_tol_px` + 3 ``sigma_px``. A roof line with nothing measurable below it agrees
        with walls below that tolerance + 1 px (the skyline detector's ``min_object_disparity_px``: a
        facade nearer than that would have given disparities). A NaN wall disparity cannot be checked
        and agrees."""
        d = getattr(obs, "disparity_px", None)
        if self.vp_facade_tol_px is None or d is None or not np.isfinite(wall_disparity_px):
            return True
        tol = self.vp_facade_tol_px + 3.0 * sigma_px
        if not np.isfinite(d):  # nothing measurable below the roof line: beyond the disparity range
            return wall_disparity_px <= tol + 1.0
        return abs(float(d) - wall_disparity_px) <= tol

    def _wall_disparity(
        self, pose: FloatArray, P_xy: FloatArray, w: MapWall, u_px: float
    ) -> tuple[float, float]:
        """Disparity of map wall ``w`` at column ``u_px`` (principal-point relative) seen from ``pose``
        and its std from the position covariance ``P_xy`` (the range along the ray to the wall's line
        ``r = (c - p) . n / (ray . n)`` moves by ``-n / (ray . n)`` per metre of position; ``d = f b /
        Z``, ``sigma_d = d^2 sigma_Z / f b``; the building's offset and the heading left out; ``ray . n``
        floored at 0.1, a wall seen at grazing incidence); NaN where that column's ray misses the wall."""
        f = self.camera.focal_px
        off = np.arctan(u_px / f)
        ang = pose[2] - off
        seg = np.array([[*w.p1_xy, *w.p2_xy]])
        rng = float(ray_segment_intersection(pose[:2], np.array([ang]), seg)[0])
        if not np.isfinite(rng):
            return float("nan"), 0.0
        fb = f * self.camera.baseline_m
        d = fb / max(rng * np.cos(off), 1e-6)
        ray = np.array([np.cos(ang), np.sin(ang)])
        n = w.outward_normal
        sigma_r = float(np.sqrt(max(n @ P_xy @ n, 0.0))) / max(abs(float(ray @ n)), 0.1)
        return d, d * d * sigma_r * np.cos(off) / fb

    def _predicted_columns(
        self, pose: FloatArray, buildings: set[int] | None = None
    ) -> list[tuple[MapWall, tuple[float, float]]]:
        """Each visible map wall (:meth:`visible_walls`) of ``buildings`` (None: all) with the image
        columns (principal-point relative) of its sampled points in view and not hidden from ``pose``."""
        out = []
        for w in self.rough_map.walls:
            if buildings is not None and w.building not in buildings:
                continue  # the ray casts below are the cost: only the candidates' walls
            pts = self._seen_points(pose, w)
            if len(pts):
                u = self._columns(self._camera_xy(pose, pts))
                out.append((w, (float(u.min()), float(u.max()))))
        return out

    def apply(
        self,
        kind: str,
        pairings: Sequence[Pairing | None],
        *,
        iterated: bool = True,
        start: dict[int, FloatArray] | None = None,
    ) -> FeatureUpdate:
        """Fuse the given pairings (one per observation of ``kind``; None = dropped) by the iterated EKF:
        solve on the dense sub-state, then feed the models linearised at the solution to the EKF (which
        gives exactly the iterated posterior). ``iterated=False`` is the plain sequential EKF. ``start``
        (e.g. :attr:`FrameAssociation.solution`) is where the iteration starts (default: the prior), so
        a subset of a frame's features converges to the minimum next to the joint solution."""
        ekf = self._filter()
        used = [p for p in pairings if p is not None]
        n_obs = len(pairings)
        matches = []
        if used:
            x0, P0, slots = self._substate([p.building for p in used])
            x_init = None
            if start:
                x_init = x0.copy()
                if -1 in start:
                    x_init[:3] = start[-1]
                for b, sl in slots.items():
                    if b in start:
                        x_init[sl : sl + 3] = start[b]
            res = iterated_update(x0, P0, slots, used, x_init=x_init) if iterated else None
            for p in used:
                if not ekf.has_landmark(p.building):
                    ekf.add_landmark(p.building, np.zeros(3), self.rough_map.buildings[p.building].pose_cov)
            for p in used:
                if res is not None:
                    s = slots[p.building]
                    robot, lm = res.x[:3], res.x[s : s + 3]
                    model: MeasurementModel = LinearizedModel.at(p.make(robot), robot, lm)
                else:
                    model = p.make(ekf.robot_mean)
                try:
                    r = ekf.update(p.z, model, landmark_id=p.building)
                except (ValueError, np.linalg.LinAlgError):
                    continue
                matches.append((p.obs, p.feature_id, p.building, r.nis))
        n_dropped = n_obs - len(matches)
        self.dropped[kind] = self.dropped.get(kind, 0) + n_dropped
        return FeatureUpdate(kind, n_obs, len(matches), n_dropped, tuple(matches))

    def update_frame(
        self, walls: Sequence[Any], vps: Sequence[Any], corners: Sequence[Any]
    ) -> tuple[FeatureUpdate, FeatureUpdate, FeatureUpdate]:
        """Associate all features of a frame jointly (:meth:`associate`), then fuse walls, vanishing
        points and corners in that order by the iterated EKF (corners only while the position std is
        at most ``corner_max_position_std_m``)."""
        limit = self.corner_max_position_std_m
        if limit is not None and corners and self.position_std_m() > limit:
            self.dropped["corner"] += len(corners)
            corners = ()
        a = self.associate(walls, vps, corners)
        return (
            self.apply("wall", a.walls, start=a.solution),
            self.apply("vanishing_point", a.vanishing_points, start=a.solution),
            self.apply("corner", a.corners, start=a.solution),
        )
