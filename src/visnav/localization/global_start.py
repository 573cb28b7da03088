"""Global start on a rough map: a particle filter over ``(x, y, theta)`` that hands over to the EKF.

The paper's EKF needs a prior of about 10 m / 10 deg. From a much wider one (e.g. 50 m and any heading)
:class:`GlobalStart` keeps ``n_particles`` pose hypotheses (Thrun, Burgard & Fox, *Probabilistic
Robotics*, 2005, Table 8.2, "MCL"):

* **prediction**: each particle moves by the odometry increment ``(ds, dtheta)`` plus a draw of the
  odometry noise (``sigma_d^2 |ds|``, ``sigma_theta^2 |ds|``, the slip model of
  :class:`visnav.localization.motion.SlipOdometryModel`, inflated by ``noise_inflation`` so that the
  particles cover the posterior);
* **weighting**: the walls of the frame (``d = alpha + beta (u - cx)``) give an observed disparity in
  ``n_columns`` image columns; each particle predicts the disparity ``f b / Z`` of the nearest map wall
  along every column's ray (one vectorised ray cast for all particles and columns against the map's
  walls within reach). The log-likelihood per column is a Gaussian in disparity of std
  ``sigma_d_px + rel_sigma * d`` mixed with a uniform outlier share ``outlier`` (trees, vehicles and
  buildings the map does not hold, and the map's own errors); particles inside a building get none.
  The frame's log-likelihood is multiplied by ``likelihood_power`` (tempering, our choice): the columns
  of one wall share a single ``(alpha, beta)`` line and the map's errors are common to a building, so
  they are far from independent, and counting every column in full lets one frame's chance fit of a
  wrong street outweigh the truth before the route has told them apart (0.1, chosen on the tune city:
  Karlsruhe, 20 starts, success 0.25 at 1, 0.35 at 0.1, both with a 2.5 m hand-over);
* **free space** (``sky_miss_share``, with ``camera_height_m``): the walls say only where something is
  seen; the sky says where nothing is. In up to ``n_columns`` columns the first non-sky row
  (:class:`~visnav.vision.skyline.SkylineResult` ``skyline_v``) bounds how high anything stands along the
  ray; a particle whose map has a wall there whose top (counted at most ``sky_wall_height_m`` = 3 m, one
  storey, since map heights are rough) stands ``sky_margin_px`` or more above that row has "seen through"
  a building. Per column the likelihood is ``sky_miss_share`` for a see-through (a demolished or
  mis-mapped building, a mis-detected sky) and ``1 - sky_miss_share`` otherwise, tempered with the walls.
  Without it, in a sparse campus where half the wall columns are trees and unmapped buildings (Singapore:
  50% of the columns seen from the true pose have no map wall within 80 m, against 19% in Karlsruhe),
  a random street pose out-scored the truth in 43% of the frames;
* **streets** (``street_off_share``): a robot on a city map drives on its streets, so every frame
  multiplies a particle's weight by ``(1 - e) exp(-r^2 / 2 s^2) + e``, ``r`` its distance to the nearest
  street centre line (:class:`StreetDistance`), ``s`` = ``street_lateral_std_m``, ``e`` =
  ``street_off_share``, the chance of being off the mapped streets (car parks, private roads). Hypotheses
  that drive through parks and across blocks die out; the truth, in its lane a metre or two off the
  centre line, keeps most of its weight. Both terms: 0.05 a priori, kept after Karlsruhe (50 starts,
  with the hand-over EKF's corner rule of :mod:`visnav.pipelines.city`: success 0.60 with both against
  0.54 streets alone and 0.56 sky alone);
* **resampling**: systematic, when the effective sample size falls below half the particles;
* **street prior** (``on_streets``, default on): a robot on a city map drives on its streets, so the
  particles start along the map's street centre lines inside the disc (offset across the street by
  ``street_lateral_std_m``, heading along it either way within ``street_heading_std_deg``; both a
  priori: a lane's width, a driver's heading). Chosen on the tune city (Karlsruhe, 20 starts:
  success 0.25 against 0.10 uniform in the disc); a map without streets near the start falls back to
  the disc;
* **hand-over**: when the particles' position spread (largest std) is below ``handover_std_m`` and the
  heading spread below ``handover_std_deg``, :meth:`estimate` gives the mean and covariance with which the
  EKF (:class:`~visnav.localization.localizer.RoughMapLocalizer`) starts (1.5 m, chosen on Karlsruhe:
  success 0.45 against 0.35 at 2.5 m; :func:`visnav.pipelines.city.global_once` allows 50 frames);
  the EKF starts from the particles' covariance times ``handover_cov_scale`` plus a floor
  (:meth:`handover_covariance`; 2 and 1 m / 2 deg, a priori).
  With ``handover_frames`` = K > 1 the spread must have stayed below both for K frames in a row (an
  option, not the paper's: a cloud that has just collapsed is often a few metres off, and the particles
  may move it back before the EKF, which matches few of a city's walls, takes over). Measured on
  Karlsruhe (50 starts): 1 / 3 / 5 frames gave success 0.60 / 0.64 / 0.60, within the noise of 50
  starts, so the default stays 1 (``docs/evaluation.md``).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from visnav.errors import ConfigError, check_positive
from visnav.geometry import densify_polyline, wrap_angle
from visnav.maps.rough_map import RoughMap
from visnav.vision.stereo import StereoCamera

FloatArray = NDArray[np.float64]

__all__ = ["GlobalStart", "GlobalStartEstimate"]


@dataclass(frozen=True)
class GlobalStartEstimate:
    """Mean ``(x, y, theta)``, covariance (3, 3), and whether the particles have converged."""

    mean: FloatArray
    cov: FloatArray
    converged: bool
    n_effective: float


@dataclass
class GlobalStart:
    """Monte Carlo localisation from a wide prior (see the module docstring)."""

    rough_map: RoughMap
    camera: StereoCamera
    n_particles: int = 3000
    n_columns: int = 40
    sigma_d_px: float = 0.5
    rel_sigma: float = 0.1
    outlier: float = 0.3
    distance_std_m_per_sqrt_m: float = 0.05
    yaw_std_rad_per_sqrt_m: float = 0.02
    noise_inflation: float = 2.0
    handover_std_m: float = 1.5
    handover_std_deg: float = 4.0
    handover_frames: int = 1
    handover_cov_scale: float = 2.0
    handover_floor_m: float = 1.0
    handover_floor_deg: float = 2.0
    max_range_m: float = 80.0
    likelihood_power: float = 0.1
    on_streets: bool = True
    street_lateral_std_m: float = 3.0
    street_heading_std_deg: float = 10.0
    street_off_share: float | None = 0.05
    camera_height_m: float | None = None
    sky_miss_share: float | None = 0.05
    sky_wall_height_m: float = 3.0
    sky_margin_px: float = 2.0
    particles: FloatArray = field(default_factory=lambda: np.zeros((0, 3)))
    log_w: FloatArray = field(default_factory=lambda: np.zeros(0))

    def __post_init__(self) -> None:
        if self.n_particles < 10:
            raise ConfigError(f"n_particles ({self.n_particles}) must be >= 10")
        if not (self.handover_floor_m >= 0 and self.handover_floor_deg >= 0):
            raise ConfigError(
                f"handover_floor_m ({self.handover_floor_m}) and handover_floor_deg "
                f"({self.handover_floor_deg}) must be >= 0"
            )
        if self.handover_frames < 1:
            raise ConfigError(f"handover_frames ({self.handover_frames}) must be >= 1")
        self._tight_frames = 0
        for name in (
            "sigma_d_px", "handover_std_m", "handover_std_deg", "max_range_m", "likelihood_power",
            "handover_cov_scale",
        ):
            check_positive(name, getattr(self, name))
        if not 0.0 < self.outlier < 1.0:
            raise ConfigError(f"outlier ({self.outlier}) must be in (0, 1)")
        self._segs = self.rough_map.segments()
        self._polys = [b.polygon_xy for b in self.rough_map.buildings]
        self._seg_heights = np.array([w.height_m for w in self.rough_map.walls], dtype=float)
        self._street_distance = None
        if self.sky_miss_share is not None and not 0.0 < self.sky_miss_share < 1.0:
            raise ConfigError(f"sky_miss_share ({self.sky_miss_share}) must be in (0, 1)")
        if self.street_off_share is not None:
            if not 0.0 < self.street_off_share < 1.0:
                raise ConfigError(f"street_off_share ({self.street_off_share}) must be in (0, 1)")
            if self.rough_map.streets:
                self._street_distance = StreetDistance(self.rough_map.streets)

    # ------------------------------------------------------------------ state
    def start(
        self,
        centre_xy: Sequence[float],
        radius_m: float,
        rng: np.random.Generator,
        heading_rad: float | None = None,
        heading_halfwidth_rad: float = np.pi,
    ) -> None:
        """Particles uniform in the disc of ``radius_m`` about ``centre_xy`` (outside the buildings) and
        uniform in heading within ``heading_halfwidth_rad`` of ``heading_rad`` (any heading by default).

        With ``on_streets`` (and streets in the map within the disc, any heading asked for), the robot
        is taken to drive on the map's streets instead: positions uniform along the street centre lines
        inside the disc, offset across the street by ``N(0, street_lateral_std_m^2)``, headings along
        the street either way plus ``N(0, street_heading_std_deg^2)``."""
        check_positive("radius_m", radius_m)
        self._tight_frames = 0
        if self.on_streets and heading_halfwidth_rad >= np.pi:
            street = self._street_particles(np.asarray(centre_xy, dtype=float), radius_m, rng)
            if street is not None:
                self.particles = street
                self.log_w = np.full(self.n_particles, -np.log(self.n_particles))
                return
        n = self.n_particles
        centre = np.asarray(centre_xy, dtype=float)

        def in_disc(m: int) -> FloatArray:
            r = radius_m * np.sqrt(rng.random(m))
            a = rng.uniform(-np.pi, np.pi, m)
            return centre + np.column_stack([r * np.cos(a), r * np.sin(a)])

        pts = self._outside_buildings(in_disc)
        if pts is None:
            raise ConfigError("the start region lies inside buildings: no free space for particles")
        h0 = 0.0 if heading_rad is None else heading_rad
        th = h0 + rng.uniform(-heading_halfwidth_rad, heading_halfwidth_rad, n)
        self.particles = np.column_stack([pts[:n], wrap_angle(th)])
        self.log_w = np.full(n, -np.log(n))

    def _street_particles(
        self, centre: FloatArray, radius_m: float, rng: np.random.Generator, spacing_m: float = 0.5
    ) -> FloatArray | None:
        """Poses on the streets within ``radius_m`` of ``centre`` (:meth:`start`); None without any."""
        points, directions = [], []
        for street in self.rough_map.streets:
            line = np.asarray(street.line_xy, dtype=float)
            for a, b in zip(line[:-1], line[1:], strict=True):
                length = float(np.hypot(*(b - a)))
                if length < 1e-9:
                    continue
                t = (np.arange(np.ceil(length / spacing_m)) + 0.5) * (spacing_m / length)
                pts = a + t[:, None] * (b - a)
                near = np.hypot(*(pts - centre).T) <= radius_m
                if near.any():
                    points.append(pts[near])
                    directions.append(np.full(int(near.sum()), np.arctan2(b[1] - a[1], b[0] - a[0])))
        if not points:
            return None
        pts, dirs = np.concatenate(points), np.concatenate(directions)

        def on_street(m: int) -> FloatArray:
            k = rng.integers(0, len(pts), m)
            across = rng.normal(0.0, self.street_lateral_std_m, m)
            heading = dirs[k] + np.pi * rng.integers(0, 2, m)
            xy = pts[k] + across[:, None] * np.column_stack([-np.sin(dirs[k]), np.cos(dirs[k])])
            th = heading + np.deg2rad(self.street_heading_std_deg) * rng.standard_normal(m)
            return np.column_stack([xy, wrap_angle(th)])

        return self._outside_buildings(on_street)

    def _outside_buildings(self, draw: Callable[[int], FloatArray], tries: int = 20) -> FloatArray | None:
        """``n_particles`` rows of ``draw(m)`` (positions in the first two columns) that lie outside the
        buildings, drawn ``2 n`` at a time; None if ``tries`` draws do not give enough."""
        n = self.n_particles
        kept: list[FloatArray] = []
        total = 0
        for _ in range(tries):
            cand = draw(2 * n)
            free = cand[~self._inside(cand[:, :2])]
            kept.append(free)
            total += len(free)
            if total >= n:
                return np.concatenate(kept)[:n]
        return None

    def _inside(self, pts: FloatArray) -> NDArray[np.bool_]:
        from matplotlib.path import Path as MplPath

        out = np.zeros(len(pts), dtype=bool)
        for p in self._polys:
            lo, hi = p.min(axis=0), p.max(axis=0)
            near = np.all((pts >= lo) & (pts <= hi), axis=1)
            if near.any():
                out[near] |= MplPath(p).contains_points(pts[near])
        return out

    # ------------------------------------------------------------------ filter
    def predict(self, ds_m: float, dtheta_rad: float, rng: np.random.Generator) -> None:
        """Move every particle by the odometry increment plus a draw of the (inflated) slip noise."""
        n = len(self.particles)
        k = self.noise_inflation
        a = abs(ds_m)
        ds = ds_m + k * self.distance_std_m_per_sqrt_m * np.sqrt(a) * rng.standard_normal(n)
        dth = dtheta_rad + k * self.yaw_std_rad_per_sqrt_m * np.sqrt(a) * rng.standard_normal(n)
        th = self.particles[:, 2]
        mid = th + 0.5 * dth
        self.particles = np.column_stack(
            [
                self.particles[:, 0] + ds * np.cos(mid),
                self.particles[:, 1] + ds * np.sin(mid),
                wrap_angle(th + dth),
            ]
        )

    def observed_columns(self, walls: Sequence[Any]) -> tuple[FloatArray, FloatArray]:
        """``(u - cx, d)`` of up to ``n_columns`` columns spread over the observed walls."""
        cam = self.camera
        u_all = np.linspace(-cam.cx_px + 2, cam.width_px - 1 - cam.cx_px - 2, self.n_columns)
        us, ds = [], []
        for u in u_all:
            for w in walls:
                if w.u_min <= u <= w.u_max:
                    d = w.alpha + w.beta * u
                    if d > 0:
                        us.append(u)
                        ds.append(d)
                    break
        return np.array(us), np.array(ds)

    def predicted_disparity(self, u: FloatArray) -> FloatArray:
        """``(P, C)`` disparity of the nearest map wall along each column's ray from every particle."""
        return self._cast(u, 0)[0]

    def _cast(self, u: FloatArray, n_elevation: int | None = None) -> tuple[FloatArray, FloatArray]:
        """Per particle and column ``u - cx``: the nearest map wall's disparity (0 where none within
        ``max_range_m``) and the largest ``tan`` elevation above the camera of the map walls' tops along
        the ray, each wall counted ``min(height, sky_wall_height_m)`` high (``-inf`` where none), the
        latter for the last ``n_elevation`` columns only (all by default; ``-inf`` for the others)."""
        cam = self.camera
        p = self.particles
        c = np.array([p[:, :2].min(axis=0) - self.max_range_m, p[:, :2].max(axis=0) + self.max_range_m])
        segs = self._segs
        keep = (
            (np.maximum(segs[:, 0], segs[:, 2]) >= c[0, 0])
            & (np.minimum(segs[:, 0], segs[:, 2]) <= c[1, 0])
            & (np.maximum(segs[:, 1], segs[:, 3]) >= c[0, 1])
            & (np.minimum(segs[:, 1], segs[:, 3]) <= c[1, 1])
        )
        segs = segs[keep]
        rise = np.minimum(self._seg_heights[keep], self.sky_wall_height_m) - (self.camera_height_m or 0.0)
        out = np.zeros((len(p), u.size))
        elev = np.full((len(p), u.size), -np.inf)
        if segs.size == 0 or u.size == 0:
            return out, elev
        first_elevation = 0 if n_elevation is None else u.size - n_elevation
        q, e = segs[:, :2], segs[:, 2:] - segs[:, :2]
        step = max(1, 200_000 // max(1, u.size * len(segs)))
        k = -u / cam.focal_px  # robot-frame lateral slope of each column's ray (left positive)
        for s0 in range(0, len(p), step):
            pp = p[s0 : s0 + step]
            ct, st = np.cos(pp[:, 2])[:, None], np.sin(pp[:, 2])[:, None]
            dx = ct - st * k[None, :]  # (B, C) ray direction per unit depth
            dy = st + ct * k[None, :]
            qo = q[None, None] - pp[:, None, None, :2]  # (B, 1, M, 2)
            den = dx[..., None] * e[None, None, :, 1] - dy[..., None] * e[None, None, :, 0]
            ok = np.abs(den) > 1e-12
            sd = np.where(ok, den, 1.0)
            z = (qo[..., 0] * e[None, None, :, 1] - qo[..., 1] * e[None, None, :, 0]) / sd
            t = (qo[..., 0] * dy[..., None] - qo[..., 1] * dx[..., None]) / sd
            hit = ok & (z > 0.5) & (t >= 0) & (t <= 1) & (z <= self.max_range_m)
            zmin = np.where(hit, z, np.inf).min(axis=-1)
            out[s0 : s0 + step] = np.where(np.isfinite(zmin), cam.fb / zmin, 0.0)
            if first_elevation < u.size:
                h, zz = hit[:, first_elevation:], z[:, first_elevation:]
                tan_top = np.where(h, rise / np.where(h, zz, 1.0), -np.inf)
                elev[s0 : s0 + step, first_elevation:] = tan_top.max(axis=-1)
        return out, elev

    def log_likelihood(
        self, walls: Sequence[Any], skyline_v: FloatArray | None = None
    ) -> tuple[FloatArray, int]:
        """The tempered log-likelihood of the frame's walls (and, with ``skyline_v``, its sky) for every
        particle (``-inf`` inside a building; module docstring) and the number of columns it rests on."""
        u, d_obs = self.observed_columns(walls)
        sky_u, sky_tan = self.sky_columns(skyline_v)
        n_columns = int(u.size + sky_u.size)
        ll = np.zeros(len(self.particles))
        if n_columns == 0:
            return ll, 0
        cast_u = np.concatenate([u, sky_u])
        d_pred, elev = self._cast(cast_u, sky_u.size)
        if u.size:
            d_pred = d_pred[:, : u.size]
            sig = self.sigma_d_px + self.rel_sigma * d_obs[None, :]
            r = (d_pred - d_obs[None, :]) / sig
            gauss = np.exp(-0.5 * r * r) / (np.sqrt(2 * np.pi) * sig)
            d_span = max(float(d_obs.max()) * 2.0, 10.0)
            lik = (1 - self.outlier) * gauss + self.outlier / d_span
            ll += np.log(lik).sum(axis=1)
        if sky_u.size:
            seen_through = elev[:, u.size :] > sky_tan[None, :]
            e = float(self.sky_miss_share)  # type: ignore[arg-type]
            ll += np.where(seen_through, np.log(e), np.log1p(-e)).sum(axis=1)
        ll *= self.likelihood_power
        ll[self._inside(self.particles[:, :2])] = -np.inf
        return ll, n_columns

    def sky_columns(self, skyline_v: FloatArray | None) -> tuple[FloatArray, FloatArray]:
        """``(u - cx, tan e)`` of up to ``n_columns`` columns where sky is seen down to row ``skyline_v[u]``
        (the first non-sky row; ``-1``: no evidence), ``e`` the elevation of that row plus
        ``sky_margin_px`` above the horizon row ``cy`` (a level camera, as in the city pipeline): a map
        wall whose top stands higher was seen through. Empty unless ``sky_miss_share`` and
        ``camera_height_m`` are set."""
        if skyline_v is None or self.sky_miss_share is None or self.camera_height_m is None:
            return np.zeros(0), np.zeros(0)
        cam = self.camera
        sky = np.asarray(skyline_v, dtype=float)
        cols = np.round(np.linspace(2, sky.size - 3, self.n_columns)).astype(int)
        rows = sky[cols]
        ok = rows > 0
        tan_e = (cam.cy_px - rows[ok] + self.sky_margin_px) / cam.focal_px
        return cols[ok] - cam.cx_px, tan_e

    def update(self, walls: Sequence[Any], skyline_v: FloatArray | None = None) -> int:
        """Weight the particles by the frame's walls (and sky, :meth:`sky_columns`, and the streets,
        :meth:`street_log_likelihood`); resample when needed. Returns the image columns used."""
        ll, n_columns = self.log_likelihood(walls, skyline_v)
        if n_columns > 0:
            self._weigh(ll + self.street_log_likelihood())
        tight = self._spread_below_handover(self._moments()[1])
        self._tight_frames = self._tight_frames + 1 if tight else 0
        return n_columns

    def _weigh(self, log_likelihood: FloatArray) -> None:
        self.log_w = self.log_w + log_likelihood
        m = np.max(self.log_w)
        if not np.isfinite(m):
            self.log_w = np.full(len(self.particles), -np.log(len(self.particles)))
            return
        self.log_w -= m + np.log(np.exp(self.log_w - m).sum())
        if self.n_effective() < 0.5 * len(self.particles):
            self._resample()

    def street_log_likelihood(self) -> FloatArray:
        """Per particle ``log((1 - e) exp(-r^2 / 2 s^2) + e)``: ``r`` its distance to the nearest street
        centre line, ``s`` = ``street_lateral_std_m``, ``e`` = ``street_off_share`` (zeros when off)."""
        if self._street_distance is None:
            return np.zeros(len(self.particles))
        r = self._street_distance(self.particles[:, :2]) / self.street_lateral_std_m
        e = float(self.street_off_share)  # type: ignore[arg-type]
        return np.log((1.0 - e) * np.exp(-0.5 * r * r) + e)

    def n_effective(self) -> float:
        w = np.exp(self.log_w)
        return float(1.0 / np.sum(w * w))

    def _resample(self) -> None:
        n = len(self.particles)
        w = np.exp(self.log_w)
        pos = (np.arange(n) + 0.5) / n  # deterministic systematic grid (no extra random draw)
        idx = np.minimum(np.searchsorted(np.cumsum(w), pos), n - 1)
        self.particles = self.particles[idx]
        self.log_w = np.full(n, -np.log(n))

    def estimate(self) -> GlobalStartEstimate:
        """Weighted mean (circular in heading), covariance, and whether to hand over: the spread below
        ``handover_std_m`` and ``handover_std_deg`` after each of the last ``handover_frames`` updates."""
        mean, cov = self._moments()
        conv = self._spread_below_handover(cov) and self._tight_frames >= self.handover_frames
        return GlobalStartEstimate(mean, cov, bool(conv), self.n_effective())

    def handover_covariance(self, cov: FloatArray) -> FloatArray:
        """The covariance the EKF starts from: the particles' ``cov`` times ``handover_cov_scale`` plus
        ``diag(handover_floor_m^2, handover_floor_m^2, handover_floor_deg^2)`` (the cloud's spread
        understates its error: the map's own errors are common to all particles)."""
        floor = np.array([self.handover_floor_m, self.handover_floor_m, np.deg2rad(self.handover_floor_deg)])
        return np.asarray(cov, dtype=float) * self.handover_cov_scale + np.diag(floor**2)

    def _spread_below_handover(self, cov: FloatArray) -> bool:
        pos_std = float(np.sqrt(np.linalg.eigvalsh(cov[:2, :2]).max()))
        return pos_std < self.handover_std_m and np.rad2deg(np.sqrt(cov[2, 2])) < self.handover_std_deg

    def _moments(self) -> tuple[FloatArray, FloatArray]:
        w = np.exp(self.log_w)
        w = w / w.sum()
        p = self.particles
        th = float(np.arctan2(w @ np.sin(p[:, 2]), w @ np.cos(p[:, 2])))
        mean = np.array([w @ p[:, 0], w @ p[:, 1], th])
        e = p - mean
        e[:, 2] = wrap_angle(e[:, 2])
        cov = (e * w[:, None]).T @ e
        return mean, 0.5 * (cov + cov.T)


class StreetDistance:
    """Distance [m] from points to the nearest street centre line: a k-d tree (SciPy) of the lines
    sampled every ``spacing_m`` (:func:`visnav.geometry.densify_polyline`; exact to ``spacing_m / 2``).
    :func:`visnav.geometry.point_segment_distance` is exact but costs particles x segments per frame."""

    def __init__(self, streets: Sequence[Any], spacing_m: float = 0.5):
        from scipy.spatial import cKDTree

        lines = [np.asarray(s.line_xy, dtype=float) for s in streets]
        samples = [densify_polyline(line, spacing_m) for line in lines if len(line) >= 2]
        self._tree = cKDTree(np.vstack(samples)) if samples else None

    def __call__(self, xy: FloatArray) -> FloatArray:
        """Distances ``(N,)`` of the points ``(N, 2)``; infinite when no street has two points."""
        pts = np.asarray(xy, dtype=float)
        if self._tree is None:
            return np.full(len(pts), np.inf)
        return self._tree.query(pts)[0]
