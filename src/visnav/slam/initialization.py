"""Landmark initialisation strategies for bearing-only SLAM: when and how a new object enters the EKF.

A bearing alone says nothing about the distance, so a new landmark cannot simply be appended to
the state. Three strategies, one interface (configure in ``__init__``, act in :meth:`observe`):

``"paper"`` -- :class:`ParticleInitializer` with ``cross_covariance=False``
    Section 4 of the seed paper: on the first sighting, samples along the bearing ray (uniform in
    range up to ``max_range_m``, the bearing error's spread across it); each later bearing reweights
    them with the sensor model ``w ~ exp(-e^2 / (2 sigma^2))``, ``e`` the angle between the sample
    and the observed bearing (Fig. 4); resampled when the weights degenerate. When the samples'
    spread falls under ``register_std_m`` the landmark joins the EKF with their mean and
    covariance, Eq. 18, and **zero** cross-covariance to the robot, Eq. 19.
``"consistent"`` -- :class:`ParticleInitializer` with ``cross_covariance=True``
    The same particle filter decides *when* a landmark's depth is known and gives the linearisation
    point, but the landmark enters the EKF by exact (linearised) Gaussian steps that use every
    buffered bearing once, against the pose it was taken from (a delayed-state filter with
    stochastic cloning, :mod:`visnav.slam.cloning`). Why: the particle weights treat the robot's
    pose error as independent from bearing to bearing, while it is strongly time-correlated, so a
    cloud can converge tight and wrong (on a head-on approach, 1-1.5 m off at a claimed 0.3 m std);
    its moments cannot be trusted as a covariance, only as a starting point. The steps:

    1. at the first sighting and at each later bearing the particle filter accepts (at most one per
       ``clone_spacing_m`` / ``clone_spacing_rad`` of robot motion, at most ``max_clones``, older
       ones thinned by marginalisation) the robot pose is cloned into the state with its exact
       cross-covariance, and the bearing buffered with it;
    2. at registration (the paper's test on the cloud), the landmark is formed from the newest clone
       ``c_a`` (a copy of the current pose) and its bearing ``z_a`` in inverse depth,
       ``l = [x_ca, y_ca, theta_ca + z_a, rho]`` with ``rho ~ N(rho_init, sigma_rho^2)``, a prior
       independent of the data (Civera et al. 2008, the same as the ``"inverse-depth"`` mode), so
       ``P_ll = J P_ca J^T + diag(0, 0, sigma^2, sigma_rho^2)`` and ``P_l,: = J P_ca,:``;
    3. the other buffered bearings ``z_j`` update the EKF as bearings from clone ``c_j``, all
       linearised at one point: the maximum a posteriori estimate of the landmark and the clones
       given those bearings (iterated EKF, Gauss-Newton started from the cloud's mean), so the
       cloud's (over-confident) moments serve only as a starting point; the bearings' information
       reaches the current robot and the map through the clones' correlations, as an undelayed
       filter would have had it;
    4. the clones are marginalised out (dropped), and the landmark becomes a 2-D point once
       ``sigma_rho / rho < convert_depth_ratio`` (at once or after later updates, exact covariance).

    A landmark counts as registered (in the map) from the cloud's test on, as in the paper mode;
    its reported covariance is the filter's, which stays honest where the cloud was tight and wrong.
``"inverse-depth"`` -- :class:`InverseDepthInitializer`
    Undelayed: the landmark enters the EKF on its first sighting as ``[x0, y0, phi, rho]`` (see
    :mod:`visnav.slam.models`) with exact cross-covariance, so every bearing -- including those the
    delayed modes spend on the particle filter -- corrects the robot too. It is converted to a 2-D
    point when its depth is known to ``convert_depth_ratio``, and counts as registered (in the map)
    once its position std falls under ``register_std_m`` (the paper's registration test, on the
    filter's covariance instead of a particle cloud's).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Literal, Protocol

import numpy as np
from numpy.typing import NDArray

from visnav.errors import ConfigError, check_positive
from visnav.estimation import EKF, ParticleSet
from visnav.geometry import wrap_angle
from visnav.slam.cloning import (
    POSE_DIM,
    CloneBearingModel,
    append_clone,
    batch_linearisation_point,
    clone_poses,
    replace_block,
)
from visnav.slam.models import InverseDepthBearingModel, inverse_depth_to_point

FloatArray = NDArray[np.float64]

Outcome = Literal["pending", "registered", "rejected"]
INIT_MODES: tuple[str, ...] = ("paper", "consistent", "inverse-depth")

__all__ = [
    "INIT_MODES",
    "InverseDepthInitializer",
    "LandmarkInitializer",
    "ParticleInitializer",
    "make_initializer",
]


class LandmarkInitializer(Protocol):
    """What :class:`~visnav.slam.ekf_slam.BearingOnlySlam` asks of an initialisation strategy."""

    @property
    def mode(self) -> str:
        """The mode's name (one of ``INIT_MODES`` for the built-in strategies)."""
        ...

    def observe(
        self, ekf: EKF, landmark_id: int, bearing_rad: float, sigma_rad: float, rng: np.random.Generator
    ) -> Outcome:
        """Use a bearing to a landmark the EKF does not hold yet; may add it to ``ekf``."""
        ...

    def maintain(self, ekf: EKF, landmark_id: int) -> None:
        """Called after each accepted EKF update of ``landmark_id`` (e.g. re-parametrise it)."""
        ...

    def gated(self, ekf: EKF, landmark_id: int) -> bool:
        """Called when a bearing to ``landmark_id`` fails the NIS gate; True if the strategy removed the
        landmark from ``ekf`` (it is then initialised afresh from its next bearing)."""
        ...

    def pending(self) -> dict[int, tuple[FloatArray, FloatArray]]:
        """Landmarks not (yet) in the EKF: id -> (mean (2,), covariance (2, 2))."""
        ...


def landmark_slot(ekf: EKF, landmark_id: int) -> int:
    """First state row of ``landmark_id`` in ``ekf`` (blocks follow the robot in insertion order)."""
    return ekf.landmark_slot(landmark_id)[0]


def pose_block(ekf: EKF) -> tuple[FloatArray, FloatArray, FloatArray]:
    """The pose part of the robot block: mean (3,), covariance (3, 3) and ``P[0:3, :]`` (3, n).

    A robot block may carry more states after the pose (odometry calibration); a landmark's
    initialisation depends on the pose only, so its cross-covariance is ``J_pose P[0:3, :]``.
    """
    return ekf.robot_mean[:3], ekf.robot_cov[:3, :3], ekf.robot_cross_cov()[:3]


# ---------------------------------------------------------------------------------------- particles
@dataclass
class _Cloud:
    particles: ParticleSet
    n_observations: int = 1
    consecutive_rejections: int = 0
    # consistent mode: the bearings buffered with a clone of the pose they were taken from
    bearings: list[float] = field(default_factory=list)
    last_clone: FloatArray | None = None


# state ids of the clone blocks of pending landmarks (kept apart from object ids, which are >= 0)
_CLONE_ID_BASE = -(1 << 40)


def clone_group_id(landmark_id: int) -> int:
    """The EKF block id of the pose clones of a pending landmark (consistent mode)."""
    return _CLONE_ID_BASE - int(landmark_id)


@dataclass(kw_only=True)
class ParticleInitializer:
    """Delayed initialisation by a particle filter (seed paper, Section 4, Eq. 18-19).

    Parameters
    ----------
    n_particles : int, default=1000
        Samples per new landmark (the paper's 1000).
    max_range_m : float, default=7.0
        Farthest sample along the ray (the paper assumes objects within 7 m).
    min_range_m : float, default=0.3
        Nearest sample along the ray.
    register_std_m : float, default=0.15
        Register once the square root of the largest eigenvalue of the samples' covariance is below
        this, metres (the paper's "predetermined threshold").
    min_observations : int, default=3
        Bearings needed (first sighting included) before a landmark may be registered.
    cross_covariance : bool, default=False
        False: Eq. 19 (the ``"paper"`` mode). True: the ``"consistent"`` mode (module docstring):
        cloned poses, the buffered bearings re-used, exact cross-covariance.
    sigma_scale : float, default=1.0
        The particle filter's bearing spread is ``sigma_scale * sigma_rad``.
    resample_ess_fraction : float, default=0.5
        Resample when the effective sample size falls under this fraction of ``n_particles``.
    roughening : float, default=0.2
        Jitter after resampling: ``roughening * extent * N^(-1/2)`` per axis (Gordon et al. 1993),
        keeps the cloud from degenerating into copies.
    gate_sigmas : float, default=4.0
        A bearing farther than this many sigmas from every sample is rejected as a wrong recognition
        (counted); after ``restart_after`` such rejections in a row the cloud is re-seeded on the ray.
    restart_after : int, default=3
    rho_init, sigma_rho : float, default=0.25, 0.25
        Consistent mode: the inverse-depth prior of a registered landmark, 1/m (as
        :class:`InverseDepthInitializer`).
    clone_spacing_m, clone_spacing_rad : float, default=0.05, 0.05
        Consistent mode: a later bearing is buffered (its pose cloned) only once the robot has moved
        this far or turned this much since the last clone of that landmark (others are left out,
        which is consistent: unused data).
    max_clones : int, default=16
        Consistent mode: clones per pending landmark; when exceeded, every second one after the first
        is marginalised out.
    convert_depth_ratio : float, default=0.1
        Consistent mode: a landmark held in inverse depth becomes a point once ``sigma_rho / rho`` is
        under this.
    """

    n_particles: int = 1000
    max_range_m: float = 7.0
    min_range_m: float = 0.3
    register_std_m: float = 0.15
    min_observations: int = 3
    cross_covariance: bool = False
    sigma_scale: float = 1.0
    resample_ess_fraction: float = 0.5
    roughening: float = 0.2
    gate_sigmas: float = 4.0
    restart_after: int = 3
    rho_init: float = 0.25
    sigma_rho: float = 0.25
    clone_spacing_m: float = 0.05
    clone_spacing_rad: float = 0.05
    max_clones: int = 16
    convert_depth_ratio: float = 0.1
    _clouds: dict[int, _Cloud] = field(default_factory=dict, init=False, repr=False)

    def __post_init__(self) -> None:
        if (
            isinstance(self.n_particles, bool)
            or not isinstance(self.n_particles, int)
            or self.n_particles < 10
        ):
            raise ConfigError(f"n_particles ({self.n_particles!r}) must be an integer >= 10")
        check_positive("max_range_m", self.max_range_m)
        check_positive("min_range_m", self.min_range_m)
        if self.min_range_m >= self.max_range_m:
            raise ConfigError(f"min_range_m ({self.min_range_m}) must be < max_range_m ({self.max_range_m})")
        check_positive("register_std_m", self.register_std_m)
        check_positive("sigma_scale", self.sigma_scale)
        check_positive("gate_sigmas", self.gate_sigmas)
        if not 0.0 < self.resample_ess_fraction <= 1.0:
            raise ConfigError(f"resample_ess_fraction ({self.resample_ess_fraction}) must be in (0, 1]")
        if self.min_observations < 1 or self.restart_after < 1:
            raise ConfigError("min_observations and restart_after must be >= 1")
        for name in ("rho_init", "sigma_rho", "convert_depth_ratio"):
            check_positive(name, getattr(self, name))
        if self.clone_spacing_m < 0 or self.clone_spacing_rad < 0:
            raise ConfigError("clone_spacing_m and clone_spacing_rad must be >= 0")
        if isinstance(self.max_clones, bool) or not isinstance(self.max_clones, int) or self.max_clones < 2:
            raise ConfigError(f"max_clones ({self.max_clones!r}) must be an integer >= 2")

    @property
    def mode(self) -> str:
        return "consistent" if self.cross_covariance else "paper"

    def pending(self) -> dict[int, tuple[FloatArray, FloatArray]]:
        return {lid: (c.particles.mean(), c.particles.covariance()) for lid, c in self._clouds.items()}

    def pending_samples(self, landmark_id: int) -> FloatArray:
        """The samples of a pending landmark, shape (N, 2) (for figures like the paper's Fig. 8d)."""
        return self._clouds[landmark_id].particles.states.copy()

    def auxiliary_ids(self) -> set[int]:
        """EKF blocks that are not landmarks: the pose clones of pending landmarks (consistent mode)."""
        return {clone_group_id(lid) for lid in self._clouds} if self.cross_covariance else set()

    def maintain(self, ekf: EKF, landmark_id: int) -> None:
        """Consistent mode: turn an inverse-depth landmark into a point once its depth is known."""
        if self.cross_covariance:
            _maybe_convert(ekf, landmark_id, self.convert_depth_ratio)

    def gated(self, ekf: EKF, landmark_id: int) -> bool:
        """Registered landmarks are kept: the particle cloud already re-seeds before registration."""
        return False

    def observe(
        self, ekf: EKF, landmark_id: int, bearing_rad: float, sigma_rad: float, rng: np.random.Generator
    ) -> Outcome:
        robot = ekf.robot_mean[:3]
        cloud = self._clouds.get(landmark_id)
        if cloud is None:
            self._start(ekf, landmark_id, robot, bearing_rad, sigma_rad, rng)
            return "pending"
        sigma2 = self._sigma2(ekf, cloud.particles.states, sigma_rad)
        pred = np.arctan2(cloud.particles.states[:, 1] - robot[1], cloud.particles.states[:, 0] - robot[0])
        e2 = wrap_angle(bearing_rad - (pred - robot[2])) ** 2 / sigma2
        if e2.min() > self.gate_sigmas**2:
            cloud.consecutive_rejections += 1
            if cloud.consecutive_rejections >= self.restart_after:
                self._start(ekf, landmark_id, robot, bearing_rad, sigma_rad, rng)
            return "rejected"
        cloud.consecutive_rejections = 0
        cloud.n_observations += 1
        cloud.particles.reweight(-0.5 * e2 - 0.5 * np.log(sigma2))
        if cloud.particles.effective_sample_size() < self.resample_ess_fraction * self.n_particles:
            self._resample(cloud.particles, rng)
        mean, cov = cloud.particles.mean(), cloud.particles.covariance()
        ready = cloud.n_observations >= self.min_observations and (
            np.sqrt(max(np.linalg.eigvalsh(cov)[-1], 0.0)) < self.register_std_m
        )
        if self.cross_covariance:
            self._buffer(ekf, landmark_id, cloud, robot, bearing_rad, force=ready)
        if not ready:
            return "pending"
        if self.cross_covariance:
            self._register_cloned(ekf, landmark_id, cloud, mean, sigma_rad)
        else:  # Eq. 18-19: the samples' moments, no correlation with the robot
            ekf.add_landmark(landmark_id, mean, cov)
        del self._clouds[landmark_id]
        return "registered"

    # -- internals
    def _seed(
        self, robot: FloatArray, bearing_rad: float, sigma_rad: float, rng: np.random.Generator
    ) -> ParticleSet:
        """Samples on the ray: range uniform in [min, max], direction theta + z + N(0, sigma)."""
        n = self.n_particles
        r = rng.uniform(self.min_range_m, self.max_range_m, n)
        a = robot[2] + bearing_rad + self.sigma_scale * sigma_rad * rng.standard_normal(n)
        return ParticleSet(np.column_stack([robot[0] + r * np.cos(a), robot[1] + r * np.sin(a)]))

    def _sigma2(self, ekf: EKF, states: FloatArray, sigma_rad: float) -> FloatArray:
        """Per-sample bearing variance: the sensor's, plus (consistent mode) ``H_r P_rr H_r^T``."""
        s2 = np.full(states.shape[0], (self.sigma_scale * sigma_rad) ** 2)
        if not self.cross_covariance:
            return s2
        robot, P, _ = pose_block(ekf)
        dx, dy = states[:, 0] - robot[0], states[:, 1] - robot[1]
        q = np.maximum(dx * dx + dy * dy, 1e-12)
        H = np.column_stack([dy / q, -dx / q, -np.ones_like(q)])  # (N, 3), Eq. 15-17
        return s2 + np.einsum("ni,ij,nj->n", H, P, H)

    def _resample(self, particles: ParticleSet, rng: np.random.Generator) -> None:
        particles.resample(rng)
        extent = np.ptp(particles.states, axis=0)
        jitter = self.roughening * extent * len(particles) ** -0.5
        particles.states = particles.states + rng.standard_normal(particles.states.shape) * jitter

    # -- consistent mode: clones of the poses of the buffered bearings
    def _start(
        self,
        ekf: EKF,
        landmark_id: int,
        robot: FloatArray,
        bearing_rad: float,
        sigma_rad: float,
        rng: np.random.Generator,
    ) -> None:
        """A new cloud on the ray (and, consistent mode, a fresh clone of the pose with the bearing)."""
        cloud = _Cloud(self._seed(robot, bearing_rad, sigma_rad, rng))
        self._clouds[landmark_id] = cloud
        if not self.cross_covariance:
            return
        gid = clone_group_id(landmark_id)
        if ekf.has_landmark(gid):  # a restart: the old clones are marginalised out
            ekf.remove_landmark(gid)
        self._buffer(ekf, landmark_id, cloud, robot, bearing_rad, force=True)

    def _buffer(
        self, ekf: EKF, landmark_id: int, cloud: _Cloud, robot: FloatArray, bearing_rad: float, *, force: bool
    ) -> None:
        """Clone the current pose and keep the bearing with it (spacing and cap: class docstring)."""
        if not force and cloud.last_clone is not None:
            moved = math.hypot(robot[0] - cloud.last_clone[0], robot[1] - cloud.last_clone[1])
            turned = abs(math.remainder(robot[2] - cloud.last_clone[2], 2 * math.pi))
            if moved < self.clone_spacing_m and turned < self.clone_spacing_rad:
                return
        gid = clone_group_id(landmark_id)
        append_clone(ekf, gid)
        cloud.bearings.append(float(bearing_rad))
        cloud.last_clone = robot.copy()
        m = len(cloud.bearings)
        if m > self.max_clones:  # marginalise every second clone after the first; keep the newest
            keep = sorted({0, *range(1, m, 2), m - 1})
            start, _ = ekf.landmark_slot(gid)
            rows = np.concatenate([start + POSE_DIM * i + np.arange(POSE_DIM) for i in keep])
            replace_block(ekf, gid, gid, rows, np.eye(rows.size))
            cloud.bearings = [cloud.bearings[i] for i in keep]

    def _register_cloned(
        self, ekf: EKF, landmark_id: int, cloud: _Cloud, cloud_mean: FloatArray, sigma_rad: float
    ) -> None:
        """Steps 2-4 of the consistent mode (module docstring)."""
        gid = clone_group_id(landmark_id)
        clones = clone_poses(ekf, gid)  # (m, 3)
        z = np.asarray(cloud.bearings)
        m = z.size
        model = InverseDepthBearingModel(sigma_rad=sigma_rad)
        start, k = ekf.landmark_slot(gid)
        rows = np.arange(start, start + k)
        a = m - 1  # the anchor: the newest clone, a copy of the current pose
        # b = [l, c_0..c_m-1] with l = [x_ca, y_ca, theta_ca + z_a, rho]: Step 2
        J = np.zeros((4 + k, k))
        J[:3, 3 * a : 3 * a + 3] = np.eye(3)
        J[4:, :] = np.eye(k)
        offset = np.zeros(4 + k)
        offset[2], offset[3] = z[a], self.rho_init
        noise = np.zeros((4 + k, 4 + k))
        noise[2, 2], noise[3, 3] = sigma_rad**2, self.sigma_rho**2
        replace_block(ekf, gid, gid, rows, J, offset, noise)
        b0 = ekf.landmark_mean(gid)
        b_init = b0.copy()  # the first iterate: the cloud's direction and depth from the anchor
        d = cloud_mean - clones[a, :2]
        b_init[2:4] = math.atan2(d[1], d[0]), 1.0 / max(math.hypot(d[0], d[1]), 1e-3)
        others = np.delete(np.arange(m), a)  # every other buffered bearing
        b_lin = batch_linearisation_point(model, b0, ekf.landmark_cov(gid), b_init, z[others], others)
        for j in others:  # Step 3
            ekf.update([z[j]], CloneBearingModel(model, b_lin, int(j)), gid)
        start, _ = ekf.landmark_slot(gid)
        replace_block(ekf, gid, landmark_id, np.arange(start, start + 4), np.eye(4))  # Step 4
        _maybe_convert(ekf, landmark_id, self.convert_depth_ratio)


def _maybe_convert(ekf: EKF, landmark_id: int, ratio: float) -> None:
    """Convert an inverse-depth landmark to a point once ``sigma_rho / rho < ratio``."""
    lm = ekf.landmark_mean(landmark_id)
    if lm.shape[0] != 4 or lm[3] <= 0:
        return
    if np.sqrt(ekf.landmark_cov(landmark_id)[3, 3]) / lm[3] < ratio:
        convert_to_point(ekf, landmark_id)


# ---------------------------------------------------------------------------------------- inverse depth
@dataclass(kw_only=True)
class InverseDepthInitializer:
    """Undelayed inverse-depth landmarks (Civera et al. 2008), converted to points once well observed.

    Parameters
    ----------
    rho_init : float, default=0.25
        Initial inverse depth, 1/m (a 4 m guess).
    sigma_rho : float, default=0.25
        Its standard deviation, 1/m: the 95 % region ``rho in [rho_init - 2 sigma, rho_init + 2 sigma]``
        covers depths from ``1 / 0.75 = 1.3`` m to infinity.
    convert_depth_ratio : float or None, default=0.1
        Re-parametrise as a 2-D point once ``sigma_rho / rho`` (the relative depth uncertainty) is
        under this; ``None`` keeps inverse depth for good.
    register_std_m : float or None, default=0.15
        A landmark enters the filter on its first sighting (undelayed), but it counts as *registered*
        -- part of the map that :meth:`registered` reports and that is evaluated -- only once the
        square root of the largest eigenvalue of its point covariance falls under this, metres: the
        paper's registration test (Section 4, the same 0.15 m as :class:`ParticleInitializer`),
        applied to the filter's own covariance. Until then it is a *candidate*: its bearings correct
        the robot, but its position is not claimed (a poster seen from one spot only, or head-on
        with a few degrees of parallax, has a depth the bearings do not fix). Registration is
        sticky (an EKF landmark's covariance never grows). ``None``: every landmark is registered.
    reseed_after : int or None, default=5
        A landmark whose last ``reseed_after`` bearings all failed the NIS gate is taken to be wrong
        (typically started from a false recognition, then made confident by it) and is removed from
        the filter (marginalised out); its next bearing starts it afresh. The particle modes do the
        same to a pending cloud (``ParticleInitializer.restart_after``). ``None``: never.
        Only if a bearing to *another* landmark passed the gate since the first of those failures: when
        nothing agrees with the robot, the robot is what is wrong (its odometry slipped beyond its
        noise model), and re-seeding would re-anchor a good landmark at the wrong heading, rotating
        the map for good (issue 12: MRCLAM, a robot turning on the spot with the only two landmarks in
        view; both were re-seeded 45 degrees off). The landmark is then kept and its bearings stay
        gated until the robot's covariance has grown to accept them again.
    """

    rho_init: float = 0.25
    sigma_rho: float = 0.25
    convert_depth_ratio: float | None = 0.1
    register_std_m: float | None = 0.15
    reseed_after: int | None = 5
    _registered: set[int] = field(default_factory=set, init=False, repr=False)
    _gated_in_a_row: dict[int, int] = field(default_factory=dict, init=False, repr=False)
    _accepted_at_first_gate: dict[int, int] = field(default_factory=dict, init=False, repr=False)
    _n_accepted: int = field(default=0, init=False, repr=False)

    def __post_init__(self) -> None:
        check_positive("rho_init", self.rho_init)
        check_positive("sigma_rho", self.sigma_rho)
        if self.convert_depth_ratio is not None:
            check_positive("convert_depth_ratio", self.convert_depth_ratio)
        if self.register_std_m is not None:
            check_positive("register_std_m", self.register_std_m)
        if self.reseed_after is not None and self.reseed_after < 1:
            raise ConfigError(f"reseed_after must be >= 1 or None, got {self.reseed_after}")

    @property
    def mode(self) -> str:
        return "inverse-depth"

    def gated(self, ekf: EKF, landmark_id: int) -> bool:
        """Count a gated bearing; after ``reseed_after`` in a row, during which another landmark's bearing
        was accepted, remove the landmark (see ``reseed_after``)."""
        if self.reseed_after is None:
            return False
        count = self._gated_in_a_row.get(landmark_id, 0) + 1
        self._gated_in_a_row[landmark_id] = count
        first = self._accepted_at_first_gate.setdefault(landmark_id, self._n_accepted)
        if count < self.reseed_after or self._n_accepted == first:
            return False
        ekf.remove_landmark(landmark_id)
        self._gated_in_a_row.pop(landmark_id, None)
        self._accepted_at_first_gate.pop(landmark_id, None)
        self._registered.discard(landmark_id)
        return True

    def pending(self) -> dict[int, tuple[FloatArray, FloatArray]]:
        return {}

    def observe(
        self, ekf: EKF, landmark_id: int, bearing_rad: float, sigma_rad: float, rng: np.random.Generator
    ) -> Outcome:
        """Add ``[x, y, theta + z, rho_init]``, ``P = J_r P_rr J_r^T + J_z sigma^2 J_z^T + sigma_rho^2``."""
        robot, P_rr, P_rx = pose_block(ekf)
        mean = np.array([robot[0], robot[1], wrap_angle(robot[2] + bearing_rad), self.rho_init])
        J_r = np.zeros((4, 3))
        J_r[:3, :3] = np.eye(3)
        P_ll = J_r @ P_rr @ J_r.T
        P_ll[2, 2] += sigma_rad**2
        P_ll[3, 3] += self.sigma_rho**2
        ekf.add_landmark(landmark_id, mean, P_ll, cross_cov=J_r @ P_rx)
        return "registered"

    def registered(self, ekf: EKF) -> set[int]:
        """Ids of the filter's landmarks that are registered (see ``register_std_m``)."""
        if self.register_std_m is None:
            return set(ekf.landmark_ids)
        return {lid for lid in ekf.landmark_ids if lid in self._registered}

    def maintain(self, ekf: EKF, landmark_id: int) -> None:
        """Register a landmark whose point is known to ``register_std_m``; convert a 4-D landmark to a
        2-D point when its depth is known well enough (exact covariance)."""
        self._n_accepted += 1
        self._gated_in_a_row.pop(landmark_id, None)
        self._accepted_at_first_gate.pop(landmark_id, None)
        if self.register_std_m is not None and landmark_id not in self._registered:
            _, cov = landmark_point(ekf, landmark_id)
            a, b, c = float(cov[0, 0]), 0.5 * float(cov[0, 1] + cov[1, 0]), float(cov[1, 1])
            largest = 0.5 * (a + c) + math.hypot(0.5 * (a - c), b)  # 2 x 2 eigenvalue, closed form
            if largest < self.register_std_m**2:
                self._registered.add(landmark_id)
        if self.convert_depth_ratio is None:
            return
        lm = ekf.landmark_mean(landmark_id)
        if lm.shape[0] != 4 or lm[3] <= 0:
            return
        sigma_rho = np.sqrt(ekf.landmark_cov(landmark_id)[3, 3])
        if sigma_rho / lm[3] >= self.convert_depth_ratio:
            return
        convert_to_point(ekf, landmark_id)


def convert_to_point(ekf: EKF, landmark_id: int) -> None:
    """Replace an inverse-depth block by its point ``g(l)``: ``P_gg = J P_ll J^T``, ``P_gr = J P_lr``."""
    start = landmark_slot(ekf, landmark_id)
    lm = ekf.landmark_mean(landmark_id)
    point, J = inverse_depth_to_point(lm)
    P = ekf.P
    block = slice(start, start + 4)
    rest = np.r_[0:start, start + 4 : ekf.n]
    cov = J @ P[block, block] @ J.T
    cross = J @ P[block][:, rest]
    ekf.remove_landmark(landmark_id)
    ekf.add_landmark(landmark_id, point, cov, cross_cov=cross)


def landmark_point(ekf: EKF, landmark_id: int) -> tuple[FloatArray, FloatArray]:
    """A landmark's world position (2,) and covariance (2, 2), whatever its parametrisation."""
    lm = ekf.landmark_mean(landmark_id)
    cov = ekf.landmark_cov(landmark_id)
    if lm.shape[0] == 2:
        return lm, cov
    point, J = inverse_depth_to_point(lm)
    return point, J @ cov @ J.T


def make_initializer(mode: str, **options: object) -> LandmarkInitializer:
    """The strategy of a mode name (``INIT_MODES``), its fields overridden by ``options``."""
    if mode == "paper":
        return ParticleInitializer(cross_covariance=False, **options)  # type: ignore[arg-type]
    if mode == "consistent":
        return ParticleInitializer(cross_covariance=True, **options)  # type: ignore[arg-type]
    if mode == "inverse-depth":
        return InverseDepthInitializer(**options)  # type: ignore[arg-type]
    raise ConfigError(f"init mode ({mode!r}) must be one of: {', '.join(INIT_MODES)}")
