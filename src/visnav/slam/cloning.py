"""Stochastic cloning for delayed landmark initialisation: past robot poses kept in the EKF state.

A delayed initialiser (the particle filter of Section 4 of the seed paper) buffers the bearings of a
new landmark until its depth is known. Those bearings were taken from *past* robot poses whose errors
are correlated with the current pose and with the map; to use them in the EKF later without
pretending they are independent, the pose at each buffered bearing is cloned into the state
(Roumeliotis & Burdick, "Stochastic cloning", ICRA 2002; the delayed-state filter of Leonard &
Rikoski 2001): a clone ``c = [x, y, theta]`` is appended with the exact covariance
``P_cc = P_rr`` and cross-covariance ``P_c,: = P_r,:`` (a copy of the robot rows), and is never
predicted afterwards, so prediction keeps its correlation with the robot right.

Every structure change here is one exact linear(ised) map of the Gaussian,
``b = J x[rows] + offset + w`` with ``w ~ N(0, N)`` independent of the state
(:func:`replace_block`): cloning (``J`` selects the robot pose), thinning or dropping clones
(marginalisation: ``J`` selects the kept rows), forming a landmark from a clone and a bearing, and
removing the clones after registration.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from visnav.estimation import EKF

FloatArray = NDArray[np.float64]

__all__ = ["CloneBearingModel", "append_clone", "clone_poses", "replace_block"]

POSE_DIM = 3


def replace_block(
    ekf: EKF,
    old_id: int | None,
    new_id: int,
    rows: NDArray[np.int64],
    J: FloatArray,
    offset: FloatArray | None = None,
    noise: FloatArray | None = None,
) -> None:
    """Replace block ``old_id`` (``None``: nothing removed) by ``b = J x[rows] + offset + w`` as ``new_id``.

    ``rows`` are state rows (robot, any block, ``old_id``'s own); ``w ~ N(0, noise)`` is independent of
    the state. Exact for the linear map: ``P_bb = J P[rows, rows] J^T + noise``, ``P_b,rest =
    J P[rows, rest]`` with ``rest`` the state after ``old_id`` is removed.
    """
    P = ekf.P
    x = ekf.x
    mean = J @ x[rows] + (0.0 if offset is None else offset)
    cov = J @ P[np.ix_(rows, rows)] @ J.T + (0.0 if noise is None else noise)
    if old_id is None:
        rest = np.arange(ekf.n)
    else:
        start, k = ekf.landmark_slot(old_id)
        rest = np.r_[0:start, start + k : ekf.n]
    cross = J @ P[np.ix_(rows, rest)]
    if old_id is not None:
        ekf.remove_landmark(old_id)
    ekf.add_landmark(new_id, mean, 0.5 * (cov + cov.T), cross_cov=cross)


def append_clone(ekf: EKF, group_id: int) -> None:
    """Append a clone of the current robot pose to block ``group_id`` (created if absent)."""
    pose = np.arange(POSE_DIM)
    if not ekf.has_landmark(group_id):
        replace_block(ekf, None, group_id, pose, np.eye(POSE_DIM))
        return
    start, k = ekf.landmark_slot(group_id)
    rows = np.r_[start : start + k, pose]
    replace_block(ekf, group_id, group_id, rows, np.eye(k + POSE_DIM))


def clone_poses(ekf: EKF, group_id: int) -> FloatArray:
    """The clones of block ``group_id``, shape (m, 3)."""
    return ekf.landmark_mean(group_id).reshape(-1, POSE_DIM)


class CloneBearingModel:
    """Bearing to an inverse-depth landmark from a cloned pose, linearised at a fixed point.

    The observed EKF block is ``b = [l (4), c_0 (3), ..., c_m (3)]`` with ``l = [x0, y0, phi, rho]``
    (:class:`~visnav.slam.models.InverseDepthBearingModel`); this bearing was taken from clone ``j``:
    ``z = h(c_j, l) + v``. The current robot does not enter (``H_r = 0``): the update reaches it, and
    the map, through the clone's cross-covariance. ``h`` is linearised at ``b_lin`` (the batch
    estimate of :class:`~visnav.slam.initialization.ParticleInitializer`): ``h(b) ~ h(b_lin) +
    H (b - b_lin)``, the last Gauss-Newton step of an iterated EKF.
    """

    dim = 1

    def __init__(self, base: object, b_lin: FloatArray, clone_index: int) -> None:
        self.base = base
        self.b_lin = b_lin
        self.landmark_dim = int(b_lin.shape[0])
        c0 = 4 + POSE_DIM * clone_index
        self._cols = np.r_[c0 : c0 + POSE_DIM, 0:4]
        H_c, H_l = base.jacobians(b_lin[c0 : c0 + POSE_DIM], b_lin[:4])  # type: ignore[attr-defined]
        self._H = np.zeros((1, self.landmark_dim))
        self._H[0, self._cols] = np.concatenate([H_c[0], H_l[0]])
        self._z_lin = base.predict(b_lin[c0 : c0 + POSE_DIM], b_lin[:4])  # type: ignore[attr-defined]

    def predict(self, robot: FloatArray, landmark: FloatArray | None) -> FloatArray:
        assert landmark is not None
        d = landmark - self.b_lin
        d[self._cols[2]] = math.remainder(d[self._cols[2]], 2 * math.pi)  # clone heading
        d[2] = math.remainder(d[2], 2 * math.pi)  # phi
        return self._z_lin + self._H @ d

    def jacobians(self, robot: FloatArray, landmark: FloatArray | None) -> tuple[FloatArray, FloatArray]:
        return np.zeros((1, POSE_DIM)), self._H

    def residual(self, z: FloatArray, z_pred: FloatArray) -> FloatArray:
        return self.base.residual(z, z_pred)  # type: ignore[attr-defined, no-any-return]

    def noise_cov(self) -> FloatArray:
        return self.base.noise_cov()  # type: ignore[attr-defined, no-any-return]


def batch_linearisation_point(
    model: object,
    b0: FloatArray,
    P_bb: FloatArray,
    b_init: FloatArray,
    z: FloatArray,
    clone_index: NDArray[np.int64],
    iterations: int = 20,
) -> FloatArray:
    """Iterated-EKF (Gauss-Newton) estimate of the block ``b = [l, c_0, ..., c_m]`` given bearings
    ``z[i]`` from clones ``clone_index[i]``: the point at which :class:`CloneBearingModel` linearises.

    ``b0``, ``P_bb``: the block's prior mean and covariance (from the EKF); ``b_init``: the first
    iterate (the particle cloud's depth). Each iterate is ``b_{i+1} = b0 + K_i (z - h(b_i) - H_i (b0 -
    b_i))`` (Bell & Cathey 1993), in covariance form (``P_bb`` may be singular: ``l``'s anchor is
    ``c_0``'s position), with step halving when the MAP cost does not fall and ``rho`` kept positive.
    """
    sigma2 = float(model.noise_cov()[0, 0])  # type: ignore[attr-defined]
    P_pinv = np.linalg.pinv(P_bb)
    R = sigma2 * np.eye(z.size)

    def wrapped(d: FloatArray) -> FloatArray:
        d = d.copy()
        d[2] = math.remainder(d[2], 2 * math.pi)
        return d

    def lin(b: FloatArray) -> tuple[FloatArray, FloatArray]:
        H = np.zeros((z.size, b.shape[0]))
        r = np.empty(z.size)
        for i, j in enumerate(clone_index):
            m = CloneBearingModel(model, b, int(j))
            H[i] = m.jacobians(b[:POSE_DIM], b)[1][0]
            r[i] = m.residual(z[i : i + 1], m.predict(b[:POSE_DIM], b))[0]
        return H, r

    def cost(b: FloatArray, r: FloatArray) -> float:
        d = wrapped(b - b0)
        return float(d @ P_pinv @ d + r @ r / sigma2)

    b = b_init.copy()
    H, r = lin(b)
    c = cost(b, r)
    for _ in range(iterations):
        S = H @ P_bb @ H.T + R
        target = b0 + P_bb @ H.T @ np.linalg.solve(S, r + H @ wrapped(b - b0))
        step = wrapped(target - b)
        for _ in range(8):
            cand = b + step
            cand[3] = max(cand[3], 1e-3)
            H_c, r_c = lin(cand)
            c_c = cost(cand, r_c)
            if c_c <= c:
                break
            step = 0.5 * step
        else:
            break
        done = float(np.max(np.abs(cand - b))) < 1e-9
        b, H, r, c = cand, H_c, r_c, c_c
        if done:
            break
    return b
