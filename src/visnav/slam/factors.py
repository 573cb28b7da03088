"""Vectorised factors of planar bearing-only SLAM: odometry between-factors and bearing factors.

The models of the EKF (:class:`visnav.estimation.BearingModel`, Eq. 8-10 and its Jacobians Eq. 15-17;
the unicycle prediction of Eq. 4-7 with a :class:`visnav.slam.models.RateOdometryModel` noise) written
for *many* factors at once, as the smoother (:mod:`visnav.slam.smoother`) needs them: every function
takes stacked arrays and returns stacked errors and Jacobians, no Python loop per factor. The tests
check each one against the single-factor EKF models and against finite differences.

Conventions: a pose is ``T_world_robot = [x_m, y_m, theta_rad]``; a between measurement ``z`` is the
pose of node ``b`` seen from node ``a`` (``visnav.geometry.relative``); errors are ``prediction - z``
(angles wrapped) and are *not* whitened here.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from visnav.errors import ConfigError
from visnav.estimation import MotionModel, integrate_odometry
from visnav.geometry import relative, wrap_angle
from visnav.sensors import OdometryLog
from visnav.slam.models import RateOdometryModel

FloatArray = NDArray[np.float64]

__all__ = [
    "BetweenFactors",
    "bearing_error",
    "between_error",
    "control_covariances",
    "inverse_depth_bearing_error",
    "inverse_depth_points",
    "odometry_between_factors",
    "sqrt_information",
]


def bearing_error(
    poses: FloatArray, points: FloatArray, z_rad: FloatArray
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Bearing errors ``h(x_r, l) - z`` and their Jacobians for M factors (Eq. 8-10, 15-17).

    ``h = atan2(l_y - y, l_x - x) - theta``; with ``d = l - p``, ``q = |d|^2``:
    ``dh/dx_r = [d_y / q, -d_x / q, -1]``, ``dh/dl = [-d_y / q, d_x / q]``.

    Parameters
    ----------
    poses : ndarray of shape (M, 3), the observing robot poses.
    points : ndarray of shape (M, 2), the observed landmarks, world frame, metres.
    z_rad : ndarray of shape (M,), measured bearings, robot frame.

    Returns
    -------
    (error (M,) rad wrapped to [-pi, pi), J_pose (M, 3), J_point (M, 2)).
    """
    d = points - poses[:, :2]
    q = np.maximum(np.einsum("mi,mi->m", d, d), 1e-12)
    err = wrap_angle(np.arctan2(d[:, 1], d[:, 0]) - poses[:, 2] - z_rad)
    j_pose = np.column_stack([d[:, 1] / q, -d[:, 0] / q, -np.ones_like(q)])
    j_point = np.column_stack([-d[:, 1] / q, d[:, 0] / q])
    return err, j_pose, j_point


def inverse_depth_bearing_error(
    poses: FloatArray, centres: FloatArray, landmarks: FloatArray, z_rad: FloatArray
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Bearing errors to M landmarks in inverse depth about fixed centres, and their Jacobians.

    A landmark ``l = [phi, rho]`` about its centre ``c`` (the place it was first seen from, a constant)
    is the point ``c + [cos phi, sin phi] / rho``: Civera et al.'s inverse-depth landmark (IEEE T-RO 2008;
    :class:`~visnav.slam.models.InverseDepthBearingModel` with ``[x0, y0] = c`` held fixed), in which a
    bearing is close to linear even while the depth is unknown. With
    ``d = rho (c - p) + [cos phi, sin phi]`` and ``q = |d|^2`` the error is
    ``atan2(d_y, d_x) - theta - z`` and the Jacobians (the model's Eq. 15-17 pattern)::

        d/d[x, y, theta] = [rho d_y / q, -rho d_x / q, -1]
        d/d[phi, rho]    = [(d_x cos phi + d_y sin phi) / q, (d_x (c_y - y) - d_y (c_x - x)) / q]

    Parameters
    ----------
    poses : ndarray of shape (M, 3), the observing robot poses.
    centres : ndarray of shape (M, 2), each landmark's centre, world frame, metres.
    landmarks : ndarray of shape (M, 2), ``[phi_rad, rho_per_m]``.
    z_rad : ndarray of shape (M,), measured bearings, robot frame.

    Returns
    -------
    (error (M,) rad wrapped to [-pi, pi), J_pose (M, 3), J_landmark (M, 2)).
    """
    phi, rho = landmarks[:, 0], landmarks[:, 1]
    c, s = np.cos(phi), np.sin(phi)
    ax, ay = centres[:, 0] - poses[:, 0], centres[:, 1] - poses[:, 1]
    dx, dy = rho * ax + c, rho * ay + s
    q = np.maximum(dx * dx + dy * dy, 1e-18)
    err = wrap_angle(np.arctan2(dy, dx) - poses[:, 2] - z_rad)
    j_pose = np.column_stack([rho * dy / q, -rho * dx / q, -np.ones_like(q)])
    j_lm = np.column_stack([(dx * c + dy * s) / q, (dx * ay - dy * ax) / q])
    return err, j_pose, j_lm


def inverse_depth_points(centres: FloatArray, landmarks: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Points ``c + [cos phi, sin phi] / rho`` (L, 2) of inverse-depth landmarks and their Jacobians
    ``d point / d [phi, rho]`` (L, 2, 2)."""
    phi, rho = landmarks[:, 0], landmarks[:, 1]
    c, s = np.cos(phi), np.sin(phi)
    points = centres + np.column_stack([c, s]) / rho[:, None]
    J = np.zeros((phi.size, 2, 2))
    J[:, 0, 0], J[:, 0, 1] = -s / rho, -c / rho**2
    J[:, 1, 0], J[:, 1, 1] = c / rho, -s / rho**2
    return points, J


def between_error(
    pose_a: FloatArray, pose_b: FloatArray, z: FloatArray
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Errors of K between-factors ``relative(a, b) - z`` and their Jacobians.

    ``relative(a, b) = [R(theta_a)^T (p_b - p_a), theta_b - theta_a]``; its Jacobians:
    ``d/dp_a = -R_a^T``, ``d/dtheta_a = dR_a^T/dtheta (p_b - p_a)``, ``d/dp_b = R_a^T``,
    ``d theta / d theta_a = -1``, ``d theta / d theta_b = 1``.

    Parameters
    ----------
    pose_a, pose_b : ndarray of shape (K, 3).
    z : ndarray of shape (K, 3), the measured relative poses.

    Returns
    -------
    (error (K, 3), J_a (K, 3, 3), J_b (K, 3, 3)).
    """
    c, s = np.cos(pose_a[:, 2]), np.sin(pose_a[:, 2])
    dx, dy = pose_b[:, 0] - pose_a[:, 0], pose_b[:, 1] - pose_a[:, 1]
    err = np.column_stack(
        [
            c * dx + s * dy - z[:, 0],
            -s * dx + c * dy - z[:, 1],
            wrap_angle(pose_b[:, 2] - pose_a[:, 2] - z[:, 2]),
        ]
    )
    k = pose_a.shape[0]
    j_a = np.zeros((k, 3, 3))
    j_a[:, 0, 0], j_a[:, 0, 1], j_a[:, 0, 2] = -c, -s, -s * dx + c * dy
    j_a[:, 1, 0], j_a[:, 1, 1], j_a[:, 1, 2] = s, -c, -c * dx - s * dy
    j_a[:, 2, 2] = -1.0
    j_b = np.zeros((k, 3, 3))
    j_b[:, 0, 0], j_b[:, 0, 1] = c, s
    j_b[:, 1, 0], j_b[:, 1, 1] = -s, c
    j_b[:, 2, 2] = 1.0
    return err, j_a, j_b


def control_covariances(motion: MotionModel, v: FloatArray, w: FloatArray, dt: FloatArray) -> FloatArray:
    """``Q`` (Eq. 6) of every odometry interval: shape (N, 2, 2) on ``(v, omega)``.

    A :class:`~visnav.slam.models.RateOdometryModel` is evaluated for all intervals at once (the same
    formula as its ``control_cov``); any other :class:`~visnav.estimation.MotionModel` through its own
    ``control_cov``, interval by interval.
    """
    if isinstance(motion, RateOdometryModel):
        var_ds, var_dth = motion.increment_variances(v * dt, w * dt, dt)
        out = np.zeros((v.shape[0], 2, 2))
        out[:, 0, 0] = var_ds / dt**2
        out[:, 1, 1] = var_dth / dt**2
        return out
    pairs = zip(v, w, dt, strict=True)
    return np.array([motion.control_cov(np.array([a, b]), float(c)) for a, b, c in pairs]).reshape(-1, 2, 2)


@dataclass(frozen=True)
class BetweenFactors:
    """Odometry between consecutive nodes: ``z[k]`` is node ``k + 1`` seen from node ``k``.

    Attributes
    ----------
    z : ndarray of shape (K, 3), relative poses from the integrated odometry.
    cov : ndarray of shape (K, 3, 3), their covariances in the frame of node ``k``.
    sqrt_info : ndarray of shape (K, 3, 3), ``W`` with ``W^T W = cov^-1`` (whitening).
    dead_reckoning : ndarray of shape (K + 1, 3), the odometry integrated to the node times (any frame:
        it starts at the origin).
    """

    z: FloatArray
    cov: FloatArray
    sqrt_info: FloatArray
    dead_reckoning: FloatArray


def sqrt_information(cov: FloatArray) -> FloatArray:
    """``W = L^-1`` for stacked covariances ``cov = L L^T`` (N, d, d), so ``|W e|^2 = e^T cov^-1 e``."""
    try:
        chol = np.linalg.cholesky(cov)
    except np.linalg.LinAlgError as exc:
        raise ConfigError(f"a factor covariance is not positive definite ({exc})") from None
    return np.linalg.inv(chol)


def odometry_between_factors(
    odometry: OdometryLog,
    node_t_s: FloatArray,
    motion: MotionModel,
    *,
    floor_sigmas: tuple[float, float, float] = (1e-3, 1e-3, 1e-3),
) -> BetweenFactors:
    """Between-factors from the odometry integrated between consecutive node times.

    The mean is the exact-arc dead reckoning (:func:`visnav.estimation.integrate_odometry`, Eq. 4-7).
    The covariance is the EKF's prediction ``P' = F_x P F_x^T + F_u Q F_u^T`` (Eq. 5-6) accumulated from
    ``P = 0`` over the odometry intervals of the segment, in closed form for all intervals at once: in
    the world frame of the dead reckoning, the unicycle's ``F_x`` products from the end of interval ``i``
    to the segment end are ``[[1, 0, -(y_e - y_i)], [0, 1, x_e - x_i], [0, 0, 1]]``, so
    ``cov = sum_i A_i Q_i A_i^T`` with ``A_i = (that product) F_u,i``. ``F_u`` is the unicycle's
    (the Taylor series of :class:`~visnav.estimation.UnicycleModel` to second order in ``dt``); ``Q`` the
    motion model's (:func:`control_covariances`). The result is rotated into the frame of node ``k``;
    ``floor_sigmas`` (m, m, rad) is added in quadrature so a robot standing still still has a
    non-singular factor.

    Parameters
    ----------
    odometry : OdometryLog
    node_t_s : ndarray of shape (K + 1,), strictly increasing, inside the odometry span.
    motion : MotionModel, the noise model (``control_cov``).
    """
    t_nodes = np.asarray(node_t_s, dtype=float)
    if t_nodes.size < 2 or np.any(np.diff(t_nodes) <= 0):
        raise ConfigError("node times must be at least two, strictly increasing")
    if t_nodes[0] < odometry.t_s[0] or t_nodes[-1] > odometry.t_s[-1]:
        raise ConfigError(
            f"node times [{t_nodes[0]}, {t_nodes[-1]}] leave the odometry span "
            f"[{odometry.t_s[0]}, {odometry.t_s[-1]}]"
        )
    dead = integrate_odometry(odometry)
    nodes = dead.interpolate(t_nodes).poses
    z = relative(nodes[:-1], nodes[1:])
    # odometry intervals cut at the node times: each piece lies inside one segment
    t_all = np.union1d(odometry.t_s, t_nodes)
    t_all = t_all[(t_all >= t_nodes[0]) & (t_all <= t_nodes[-1])]
    t_mid = 0.5 * (t_all[:-1] + t_all[1:])
    src = np.clip(np.searchsorted(odometry.t_s, t_mid, side="right") - 1, 0, len(odometry) - 1)
    v, w, dt = odometry.v_mps[src], odometry.omega_radps[src], np.diff(t_all)
    seg = np.searchsorted(t_nodes, t_mid, side="right") - 1  # segment of each piece
    at = dead.interpolate(t_all).poses
    start, end = at[:-1], at[1:]  # poses at the start and the end of each piece
    Q = control_covariances(motion, v, w, dt)
    c, s = np.cos(start[:, 2]), np.sin(start[:, 2])
    dt2 = dt * dt
    F_u = np.zeros((dt.size, 3, 2))
    F_u[:, 0, 0], F_u[:, 1, 0] = dt * c - 0.5 * w * dt2 * s, dt * s + 0.5 * w * dt2 * c
    F_u[:, 0, 1], F_u[:, 1, 1] = -0.5 * v * dt2 * s, 0.5 * v * dt2 * c
    F_u[:, 2, 1] = dt
    lever = nodes[1:][seg, :2] - end[:, :2]  # segment end minus piece end
    A = F_u.copy()
    A[:, 0, :] -= lever[:, 1, None] * F_u[:, 2, :]
    A[:, 1, :] += lever[:, 0, None] * F_u[:, 2, :]
    terms = np.einsum("nij,njk,nlk->nil", A, Q, A)
    cov_world = np.zeros((z.shape[0], 3, 3))
    np.add.at(cov_world, seg, terms)
    R = np.zeros((z.shape[0], 3, 3))  # world -> node-k frame
    ca, sa = np.cos(nodes[:-1, 2]), np.sin(nodes[:-1, 2])
    R[:, 0, 0], R[:, 0, 1], R[:, 1, 0], R[:, 1, 1], R[:, 2, 2] = ca, sa, -sa, ca, 1.0
    cov = np.einsum("kij,kjl,kml->kim", R, cov_world, R) + np.diag(np.square(floor_sigmas))[None]
    cov = 0.5 * (cov + np.swapaxes(cov, 1, 2))
    return BetweenFactors(z=z, cov=cov, sqrt_info=sqrt_information(cov), dead_reckoning=nodes)
