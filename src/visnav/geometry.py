"""Planar geometry: SE(2) poses, angle wrapping, point transforms, lines and segments.

Conventions
-----------
* A pose is an array ``[x_m, y_m, theta_rad]`` of shape ``(3,)``, or a stack of shape ``(N, 3)``.
  ``T_a_b`` is the pose of frame ``b`` expressed in frame ``a`` (GTSAM's ``aTb``), so
  ``compose(T_a_b, T_b_c) == T_a_c`` and ``transform_points(T_a_b, p_b) == p_a``.
* Angles are radians, wrapped to ``[-pi, pi)``.
* Points are ``(x, y)`` rows of shape ``(N, 2)``; a segment is ``(x0, y0, x1, y1)``.
* A line in Hessian normal form is ``(nx, ny, c)`` with ``nx*x + ny*y = c`` and ``|n| = 1``.

All functions are pure and broadcast over leading dimensions where noted.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

FloatArray = NDArray[np.float64]

__all__ = [
    "wrap_angle",
    "angle_diff",
    "compose",
    "inverse",
    "relative",
    "transform_points",
    "rotation_matrix",
    "arc_displacement",
    "arc_step",
    "point_segment_distance",
    "densify_polyline",
    "segment_intersection",
    "ray_segment_intersection",
    "fit_line_tls",
    "line_point_distance",
    "line_intersection",
]


def wrap_angle(angle_rad: ArrayLike) -> FloatArray:
    """Wrap angles to ``[-pi, pi)``; any shape."""
    a = np.asarray(angle_rad, dtype=float)
    return (a + np.pi) % (2.0 * np.pi) - np.pi


def angle_diff(a_rad: ArrayLike, b_rad: ArrayLike) -> FloatArray:
    """The signed smallest difference ``a - b``, wrapped to ``[-pi, pi)``."""
    return wrap_angle(np.asarray(a_rad, dtype=float) - np.asarray(b_rad, dtype=float))


def _as_pose(pose: ArrayLike) -> FloatArray:
    p = np.asarray(pose, dtype=float)
    if p.shape[-1] != 3:
        raise ValueError(f"a pose has 3 components (x, y, theta), got shape {p.shape}")
    return p


def rotation_matrix(theta_rad: float) -> FloatArray:
    """The 2x2 rotation ``R(theta)`` taking frame-b vectors to frame-a when ``theta`` is b's heading in a."""
    c, s = np.cos(theta_rad), np.sin(theta_rad)
    return np.array([[c, -s], [s, c]])


def compose(T_a_b: ArrayLike, T_b_c: ArrayLike) -> FloatArray:
    """``T_a_c = T_a_b (+) T_b_c``; broadcasts over leading dimensions."""
    ab = _as_pose(T_a_b)
    bc = _as_pose(T_b_c)
    c, s = np.cos(ab[..., 2]), np.sin(ab[..., 2])
    x = ab[..., 0] + c * bc[..., 0] - s * bc[..., 1]
    y = ab[..., 1] + s * bc[..., 0] + c * bc[..., 1]
    th = wrap_angle(ab[..., 2] + bc[..., 2])
    return np.stack(np.broadcast_arrays(x, y, th), axis=-1)


def inverse(T_a_b: ArrayLike) -> FloatArray:
    """``T_b_a``, the inverse pose; broadcasts over leading dimensions."""
    ab = _as_pose(T_a_b)
    c, s = np.cos(ab[..., 2]), np.sin(ab[..., 2])
    x = -c * ab[..., 0] - s * ab[..., 1]
    y = s * ab[..., 0] - c * ab[..., 1]
    return np.stack([x, y, wrap_angle(-ab[..., 2])], axis=-1)


def relative(T_w_a: ArrayLike, T_w_b: ArrayLike) -> FloatArray:
    """``T_a_b = inverse(T_w_a) (+) T_w_b``: pose of b seen from a (the "ominus" of odometry)."""
    return compose(inverse(T_w_a), T_w_b)


def transform_points(T_a_b: ArrayLike, points_b: ArrayLike) -> FloatArray:
    """Map points of shape ``(..., 2)`` from frame b to frame a with a single pose ``T_a_b``."""
    ab = _as_pose(T_a_b)
    p = np.asarray(points_b, dtype=float)
    if p.shape[-1] != 2:
        raise ValueError(f"points have 2 components (x, y), got shape {p.shape}")
    return p @ rotation_matrix(float(ab[2])).T + ab[:2]


def arc_displacement(ds_m: ArrayLike, dtheta_rad: ArrayLike) -> tuple[FloatArray, FloatArray]:
    """Exact body-frame displacement ``(dx_m, dy_m)`` of an arc of length ``ds_m`` turning ``dtheta_rad``.

    Broadcasts ``ds_m`` against ``dtheta_rad``; both outputs have the broadcast shape. The frame is the
    robot frame at the start of the arc.
    """
    ds = np.asarray(ds_m, dtype=float)
    dth = np.asarray(dtheta_rad, dtype=float)
    # sin(a)/a = sinc(a/pi);  (1 - cos a)/a = (a/2) * (sin(a/2)/(a/2))^2 = (a/2) * sinc(a/(2 pi))^2
    dx = ds * np.sinc(dth / np.pi)
    dy = ds * 0.5 * dth * np.sinc(dth / (2.0 * np.pi)) ** 2
    return dx, dy


def arc_step(T_world_robot: ArrayLike, ds_m: ArrayLike, dtheta_rad: ArrayLike) -> FloatArray:
    """Advance pose(s) ``(..., 3)`` along exact arcs of length ``ds_m`` and heading change ``dtheta_rad``.

    Returns the new ``T_world_robot`` with theta wrapped to ``[-pi, pi)``; broadcasts over leading
    dimensions (a pose stack with per-pose increments, or one pose with many increments).
    """
    p = np.asarray(T_world_robot, dtype=float)
    dx, dy = arc_displacement(ds_m, dtheta_rad)
    c, s = np.cos(p[..., 2]), np.sin(p[..., 2])
    x = p[..., 0] + c * dx - s * dy
    y = p[..., 1] + s * dx + c * dy
    th = wrap_angle(p[..., 2] + np.asarray(dtheta_rad, dtype=float))
    return np.stack(np.broadcast_arrays(x, y, th), axis=-1)


def point_segment_distance(points: ArrayLike, segments: ArrayLike) -> FloatArray:
    """Euclidean distance of every point ``(N, 2)`` to every segment ``(M, 4)``: shape ``(N, M)``."""
    p = np.atleast_2d(np.asarray(points, dtype=float))[:, None, :]
    seg = np.atleast_2d(np.asarray(segments, dtype=float))[None, :, :]
    a, b = seg[..., 0:2], seg[..., 2:4]
    ab = b - a
    denom = np.sum(ab * ab, axis=-1)
    t = np.where(denom > 0, np.sum((p - a) * ab, axis=-1) / np.where(denom > 0, denom, 1.0), 0.0)
    t = np.clip(t, 0.0, 1.0)
    closest = a + t[..., None] * ab
    return np.linalg.norm(p - closest, axis=-1)


def densify_polyline(points: ArrayLike, step_m: float) -> FloatArray:
    """The polyline ``(N, 2)`` with points inserted so that consecutive points are at most ``step_m``
    apart (its vertices kept, in order)."""
    pts = np.atleast_2d(np.asarray(points, dtype=float))
    out = [pts[:1]]
    for a, b in zip(pts[:-1], pts[1:], strict=True):
        n = int(np.ceil(np.hypot(*(b - a)) / step_m))
        t = np.linspace(0, 1, max(n, 1) + 1)[1:, None]
        out.append(a + t * (b - a))
    return np.vstack(out)


def _cross(u: FloatArray, v: FloatArray) -> FloatArray:
    return u[..., 0] * v[..., 1] - u[..., 1] * v[..., 0]


def segment_intersection(seg_a: ArrayLike, seg_b: ArrayLike) -> FloatArray | None:
    """The intersection point of two segments ``(x0, y0, x1, y1)``, or ``None`` if they do not meet.

    Parallel (including collinear, overlapping) segments return ``None``.
    """
    a = np.asarray(seg_a, dtype=float)
    b = np.asarray(seg_b, dtype=float)
    p, r = a[:2], a[2:] - a[:2]
    q, s = b[:2], b[2:] - b[:2]
    denom = float(_cross(r, s))
    if abs(denom) < 1e-15:
        return None
    t = float(_cross(q - p, s)) / denom
    u = float(_cross(q - p, r)) / denom
    if 0.0 <= t <= 1.0 and 0.0 <= u <= 1.0:
        return p + t * r
    return None


def ray_segment_intersection(origin: ArrayLike, angles_rad: ArrayLike, segments: ArrayLike) -> FloatArray:
    """Distance along each ray from ``origin`` to the nearest segment; ``inf`` where none is hit.

    Parameters
    ----------
    origin : array of shape (2,)
    angles_rad : array of shape (K,), ray directions in the world frame
    segments : array of shape (M, 4)

    Returns
    -------
    ndarray of shape (K,): range in the units of the inputs.
    """
    o = np.asarray(origin, dtype=float)
    ang = np.atleast_1d(np.asarray(angles_rad, dtype=float))
    seg = np.atleast_2d(np.asarray(segments, dtype=float))
    if seg.size == 0:
        return np.full(ang.shape, np.inf)
    d = np.stack([np.cos(ang), np.sin(ang)], axis=-1)[:, None, :]  # (K, 1, 2)
    q = seg[None, :, 0:2]
    s = seg[None, :, 2:4] - seg[None, :, 0:2]  # (1, M, 2)
    qo = q - o
    denom = _cross(d, s)  # (K, M)
    ok = np.abs(denom) > 1e-12
    safe = np.where(ok, denom, 1.0)
    t = _cross(qo, s) / safe  # distance along the ray
    u = _cross(qo, d) / safe  # position along the segment
    hit = ok & (t >= 0.0) & (u >= 0.0) & (u <= 1.0)
    return np.where(hit, t, np.inf).min(axis=1)


def fit_line_tls(points: ArrayLike) -> tuple[FloatArray, float]:
    """Total-least-squares line through ``points`` ``(N >= 2, 2)``.

    Returns
    -------
    line : ndarray of shape (3,), ``(nx, ny, c)`` with ``nx*x + ny*y = c``, ``|n| = 1`` and ``c >= 0``.
    rms : float, root-mean-square orthogonal residual.
    """
    p = np.asarray(points, dtype=float)
    if p.ndim != 2 or p.shape[1] != 2 or p.shape[0] < 2:
        raise ValueError(f"fit_line_tls needs points of shape (N >= 2, 2), got {p.shape}")
    centroid = p.mean(axis=0)
    # The normal is the right singular vector of the smallest singular value.
    _, sv, vt = np.linalg.svd(p - centroid, full_matrices=False)
    normal = vt[-1]
    c = float(normal @ centroid)
    if c < 0:
        normal, c = -normal, -c
    rms = float(sv[-1] / np.sqrt(p.shape[0]))
    return np.array([normal[0], normal[1], c]), rms


def line_point_distance(line: ArrayLike, points: ArrayLike) -> FloatArray:
    """Signed orthogonal distance of points ``(N, 2)`` to a Hessian-form line ``(nx, ny, c)``."""
    ln = np.asarray(line, dtype=float)
    p = np.atleast_2d(np.asarray(points, dtype=float))
    return p @ ln[:2] - ln[2]


def line_intersection(line_a: ArrayLike, line_b: ArrayLike) -> FloatArray | None:
    """Intersection of two Hessian-form lines, or ``None`` when they are parallel."""
    a = np.asarray(line_a, dtype=float)
    b = np.asarray(line_b, dtype=float)
    m = np.array([a[:2], b[:2]])
    if abs(np.linalg.det(m)) < 1e-12:
        return None
    return np.linalg.solve(m, np.array([a[2], b[2]]))
