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
    The same particle filter, but (a) a sample's likelihood also accounts for the robot's own pose
    uncertainty (``sigma^2 + H_r P_rr H_r^T``), so the cloud does not collapse on a biased robot
    estimate, and (b) registration composes the robot's uncertainty properly: the cloud is expressed
    in the current robot frame and re-attached to the robot, ``l = t + R(theta) m_rel``, with
    ``P_ll = G_r P_rr G_r^T + R P_rel R^T`` and cross-covariance ``G_r P_r,:`` instead of Eq. 19's zero.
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
from visnav.geometry import rotation_matrix, wrap_angle
from visnav.slam.models import inverse_depth_to_point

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
        False: Eq. 19 (the ``"paper"`` mode). True: the ``"consistent"`` mode (module docstring).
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

    @property
    def mode(self) -> str:
        return "consistent" if self.cross_covariance else "paper"

    def pending(self) -> dict[int, tuple[FloatArray, FloatArray]]:
        return {lid: (c.particles.mean(), c.particles.covariance()) for lid, c in self._clouds.items()}

    def pending_samples(self, landmark_id: int) -> FloatArray:
        """The samples of a pending landmark, shape (N, 2) (for figures like the paper's Fig. 8d)."""
        return self._clouds[landmark_id].particles.states.copy()

    def maintain(self, ekf: EKF, landmark_id: int) -> None:
        return None

    def observe(
        self, ekf: EKF, landmark_id: int, bearing_rad: float, sigma_rad: float, rng: np.random.Generator
    ) -> Outcome:
        robot = ekf.robot_mean[:3]
        cloud = self._clouds.get(landmark_id)
        if cloud is None:
            self._clouds[landmark_id] = _Cloud(self._seed(robot, bearing_rad, sigma_rad, rng))
            return "pending"
        sigma2 = self._sigma2(ekf, cloud.particles.states, sigma_rad)
        pred = np.arctan2(cloud.particles.states[:, 1] - robot[1], cloud.particles.states[:, 0] - robot[0])
        e2 = wrap_angle(bearing_rad - (pred - robot[2])) ** 2 / sigma2
        if e2.min() > self.gate_sigmas**2:
            cloud.consecutive_rejections += 1
            if cloud.consecutive_rejections >= self.restart_after:
                self._clouds[landmark_id] = _Cloud(self._seed(robot, bearing_rad, sigma_rad, rng))
            return "rejected"
        cloud.consecutive_rejections = 0
        cloud.n_observations += 1
        cloud.particles.reweight(-0.5 * e2 - 0.5 * np.log(sigma2))
        if cloud.particles.effective_sample_size() < self.resample_ess_fraction * self.n_particles:
            self._resample(cloud.particles, rng)
        mean, cov = cloud.particles.mean(), cloud.particles.covariance()
        if cloud.n_observations < self.min_observations:
            return "pending"
        if np.sqrt(max(np.linalg.eigvalsh(cov)[-1], 0.0)) >= self.register_std_m:
            return "pending"
        self._register(ekf, landmark_id, cloud.particles, mean, cov)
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

    def _register(
        self, ekf: EKF, landmark_id: int, particles: ParticleSet, mean: FloatArray, cov: FloatArray
    ) -> None:
        if not self.cross_covariance:  # Eq. 18-19: the samples' moments, no correlation with the robot
            ekf.add_landmark(landmark_id, mean, cov)
            return
        robot, P_rr, P_rx = pose_block(ekf)
        R = rotation_matrix(float(robot[2]))
        rel = (particles.states - robot[:2]) @ R  # samples in the current robot frame, (N, 2)
        w = particles.weights
        m_rel = w @ rel
        d = rel - m_rel
        P_rel = (d * w[:, None]).T @ d
        lm = robot[:2] + R @ m_rel
        G_r = np.array([[1.0, 0.0, -(lm[1] - robot[1])], [0.0, 1.0, lm[0] - robot[0]]])
        P_ll = G_r @ P_rr @ G_r.T + R @ P_rel @ R.T
        ekf.add_landmark(landmark_id, lm, P_ll, cross_cov=G_r @ P_rx)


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
    """

    rho_init: float = 0.25
    sigma_rho: float = 0.25
    convert_depth_ratio: float | None = 0.1
    register_std_m: float | None = 0.15
    _registered: set[int] = field(default_factory=set, init=False, repr=False)

    def __post_init__(self) -> None:
        check_positive("rho_init", self.rho_init)
        check_positive("sigma_rho", self.sigma_rho)
        if self.convert_depth_ratio is not None:
            check_positive("convert_depth_ratio", self.convert_depth_ratio)
        if self.register_std_m is not None:
            check_positive("register_std_m", self.register_std_m)

    @property
    def mode(self) -> str:
        return "inverse-depth"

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
