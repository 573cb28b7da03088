"""Bearing-only SLAM by incremental smoothing: nonlinear least squares over keyframe poses and landmarks.

Where the EKF of the URAI 2006 paper (:class:`visnav.slam.BearingOnlySlam`) linearises each bearing
once, at the estimate of the moment, and then forgets the poses it came from, this estimator keeps
every keyframe pose and re-linearises all factors at every solve (a factor graph in the sense of
Dellaert and Kaess, "Factor graphs for robot perception", 2017), with NumPy and ``scipy.sparse`` only.

The problem
-----------
Variables: keyframe poses ``X_k = [x, y, theta]`` (nodes every ``keyframe_dt_s`` and at every bearing
time stamp) and landmark points ``l_j = [x, y]``. Minimise::

    |W_0 (X_0 - x_start)|^2 + sum_k |W_k (relative(X_k, X_k+1) - z_k)|^2
        + sum_i 2 rho((h(X_k(i), l_j(i)) - z_i) / sigma)

* the start prior (``start_cov``) fixes the gauge (the map frame), as the EKF's known start does;
* odometry between-factors (:func:`visnav.slam.factors.odometry_between_factors`): the odometry
  integrated between node times (Eq. 4-7), covariance from the motion model's ``Q`` propagated as the
  EKF predicts (Eq. 5-6);
* bearing factors (:func:`visnav.slam.factors.bearing_error`): the paper's ``h`` (Eq. 8-10), its
  Jacobians (Eq. 15-17) and noise ``sigma`` (the ``R`` of Eq. 14), with a robust loss ``rho`` (Huber or
  Cauchy, threshold ``loss_scale`` sigmas) so a wrong identity cannot pull the map.

Inference: Levenberg-Marquardt on the normal equations ``(J^T J + lambda diag) dx = -J^T r``, the robust
loss by iteratively re-weighted least squares (the weights of the bearing rows recomputed at every
linearisation), the sparse Jacobian assembled from COO index arrays for all factors at once, the
system solved by sparse LU (``scipy.sparse.linalg.splu``, fill-reducing column ordering).

Online operation
----------------
The data are processed in time order. Every ``solve_every_s`` seconds of data the new keyframes are
appended (initialised by composing the odometry onto the last estimate), the new bearings join as
factors, landmarks whose buffered rays intersect well are initialised (least-squares ray
intersection, :func:`visnav.slam.gtsam_reference.triangulate_bearings`, with the baseline, parallax,
depth and residual tests described there) together with *all* their buffered bearings, and
``online_iterations`` LM iterations re-solve the whole graph warm-started from the previous solution.
The pose of each keyframe right after the first solve that contains it is the online estimate
(``online_trajectory_``, delay at most ``solve_every_s``), the one before it the strictly causal
estimate (``causal_trajectory_``: the last solution and the odometry since); at the end the graph is solved to
convergence (the smoothed estimate, :class:`~visnav.slam.ekf_slam.SlamResult`).

Covariances come from the Gauss-Newton information matrix ``H = J^T J`` at the solution, without
inverting it: with poses ``P`` and landmarks ``L``, ``H = [[A, B], [B^T, C]]`` and ``A`` block
tridiagonal (odometry couples consecutive poses only), the landmark marginals are
``S^-1 = (C - B^T A^-1 B)^-1`` (a Schur complement of size 2 x landmarks, ``A^-1 B`` by sparse LU) and
the pose marginals are the diagonal blocks of ``A^-1 + (A^-1 B) S^-1 (A^-1 B)^T``, ``A^-1``'s from the
block-tridiagonal recursion (the Rauch-Tung-Striebel pattern).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import scipy.sparse as sp
from numpy.typing import ArrayLike, NDArray
from scipy.linalg import cho_factor, cho_solve, cho_solve_banded, cholesky_banded

from visnav.errors import ConfigError, check_positive
from visnav.estimation import MotionModel, integrate_odometry
from visnav.geometry import compose, relative, wrap_angle
from visnav.sensors import OdometryLog
from visnav.slam.ekf_slam import LandmarkEstimate, SlamResult, SlamStats
from visnav.slam.factors import BetweenFactors, bearing_error, between_error, odometry_between_factors
from visnav.slam.gtsam_reference import triangulate_bearings
from visnav.slam.models import RateOdometryModel
from visnav.trajectory import Trajectory

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]

__all__ = [
    "LOSSES",
    "ArrowSolver",
    "BearingOnlySmoother",
    "block_tridiagonal_inverse_blocks",
    "robust_weights",
]

LOSSES = ("huber", "cauchy", "linear")


def robust_weights(r: FloatArray, loss: str, scale: float) -> tuple[FloatArray, FloatArray]:
    """IRLS weights ``w(r) = rho'(r) / r`` and losses ``rho(r)`` of whitened residuals ``r``.

    ``huber``: ``rho = r^2 / 2`` for ``|r| <= k``, ``k |r| - k^2 / 2`` beyond; ``cauchy``:
    ``rho = k^2 / 2 log(1 + (r / k)^2)``; ``linear``: plain least squares.
    """
    a = np.abs(r)
    if loss == "huber":
        inside = a <= scale
        w = np.where(inside, 1.0, scale / np.maximum(a, 1e-300))
        rho = np.where(inside, 0.5 * r * r, scale * a - 0.5 * scale * scale)
    elif loss == "cauchy":
        u = (r / scale) ** 2
        w = 1.0 / (1.0 + u)
        rho = 0.5 * scale * scale * np.log1p(u)
    else:
        w, rho = np.ones_like(r), 0.5 * r * r
    return w, rho


def block_tridiagonal_inverse_blocks(diag: FloatArray, upper: FloatArray) -> FloatArray:
    """Diagonal blocks of ``A^-1`` for a symmetric positive-definite block-tridiagonal ``A``.

    ``diag`` (N, d, d) are ``A_kk``, ``upper`` (N - 1, d, d) are ``A_k,k+1``. Forward elimination
    ``S_0 = A_00``, ``S_k = A_kk - A_k-1,k^T S_k-1^-1 A_k-1,k``; backward
    ``Sigma_N-1 = S_N-1^-1``, ``Sigma_k = S_k^-1 + G_k Sigma_k+1 G_k^T`` with ``G_k = -S_k^-1 A_k,k+1``
    (the Rauch-Tung-Striebel smoother's recursion). O(N d^3). Returns (N, d, d).
    """
    n = diag.shape[0]
    s_inv = np.empty_like(diag)
    s = diag[0]
    s_inv[0] = np.linalg.inv(s)
    for k in range(1, n):
        o = upper[k - 1]
        s = diag[k] - o.T @ s_inv[k - 1] @ o
        s_inv[k] = np.linalg.inv(s)
    out = np.empty_like(diag)
    out[-1] = s_inv[-1]
    for k in range(n - 2, -1, -1):
        g = -s_inv[k] @ upper[k]
        out[k] = s_inv[k] + g @ out[k + 1] @ g.T
    return 0.5 * (out + np.swapaxes(out, 1, 2))


class ArrowSolver:
    """Solve ``H x = b`` for the smoother's information matrix by the Schur complement of the landmarks.

    The variables are ordered poses first, landmarks last; ``H = [[A, B], [B^T, C]]`` with ``A``
    (3N x 3N) banded (block tridiagonal: odometry couples consecutive keyframes only, so 5
    super-diagonals), ``C`` (2L x 2L) small. ``A`` is factored by banded Cholesky (LAPACK ``pbtrf``,
    O(N)), ``X = A^-1 [B, b_p]``, the reduced system ``S = C - B^T A^-1 B`` (2L x 2L) solved densely,
    then back-substituted: ``x_l = S^-1 (b_l - B^T A^-1 b_p)``, ``x_p = A^-1 (b_p - B x_l)``.
    Measured on MRCLAM Dataset 6 robot 3 (12 161 variables): a few ms a solve, where sparse LU took
    24 ms in this natural order and 262 ms with a COLAMD ordering.

    Raises ``numpy.linalg.LinAlgError`` when ``A`` or ``S`` is not positive definite.
    """

    def __init__(self, H: sp.spmatrix, n_pose_vars: int) -> None:
        H = sp.csr_matrix(H)
        m = n_pose_vars
        A = H[:m, :m]
        ab = np.zeros((6, m))
        for k in range(6):
            ab[5 - k, k:] = A.diagonal(k)
        self._chol = cholesky_banded(ab, lower=False)
        self._B = H[:m, m:].toarray()
        self._m = m
        self.A_inv_B = cho_solve_banded((self._chol, False), self._B) if self._B.size else self._B
        S = H[m:, m:].toarray() - self._B.T @ self.A_inv_B
        self.S = 0.5 * (S + S.T)
        self._S_chol = cho_factor(self.S) if self.S.size else None

    def solve(self, b: FloatArray) -> FloatArray:
        m = self._m
        y = cho_solve_banded((self._chol, False), b[:m])
        if self._S_chol is None:
            return y
        x_l = cho_solve(self._S_chol, b[m:] - self._B.T @ y)
        return np.concatenate([y - self.A_inv_B @ x_l, x_l])


@dataclass
class _Graph:
    """The factor graph under construction (active part of the preallocated node arrays)."""

    poses: FloatArray  # (N, 3) all keyframes; the first n_active are in the graph
    n_active: int
    landmarks: FloatArray  # (L, 2)
    landmark_ids: list[int]
    f_pose: IntArray  # (M,) bearing factor -> node
    f_lm: IntArray  # (M,) bearing factor -> landmark slot
    f_z: FloatArray  # (M,) bearing, rad
    registered_t_s: dict[int, float] = field(default_factory=dict)


class BearingOnlySmoother:
    """Incremental smoothing for bearing-only SLAM (module notes; Eq. 4-10, 14-17 as factors).

    Parameters
    ----------
    bearing_sigma_rad : float, default=0.01
        Standard deviation of a bearing, rad (the ``R`` of Eq. 14).
    motion : MotionModel, default=RateOdometryModel()
        Odometry noise ``Q`` (``control_cov``) of the between-factors.
    keyframe_dt_s : float, default=0.5
        Longest time between keyframes (there is also one at every bearing time stamp).
    loss : {"huber", "cauchy", "linear"}, default="huber"
        Robust loss on the whitened bearing residuals.
    loss_scale : float, default=1.345
        Its threshold, in bearing sigmas (1.345: 95 % efficiency on Gaussian data for Huber).
    solve_every_s : float, default=5.0
        Data time between online re-solves.
    online_iterations : int, default=2
        LM iterations per online re-solve.
    max_iterations : int, default=30
        LM iterations of the final solve (stops earlier on convergence).
    tolerance : float, default=1e-6
        Convergence: relative cost decrease or largest step component.
    init_max_relative_sigma : float, default=0.1
        A landmark is initialised when the intersection of its buffered rays is well conditioned: the
        largest standard deviation of the point (from the bearing sigma and the ray geometry) at most
        this fraction of its median depth (0.1: the point is then known well enough for the bearing
        to be near-linear in it, the level of Civera et al.'s linearity index). A head-on approach
        (little parallax) waits; a close one with a short baseline does not have to.
    init_min_sightings, init_min_parallax_deg, init_min_baseline_m, init_min_depth_m, init_max_range_m,
    init_max_rms_m, init_max_buffer :
        The other initialisation tests (as in :mod:`visnav.slam.gtsam_reference`): at least that many
        rays, parallax at the point, baseline of the positions, depths in range, RMS ray distance.
    init_gate_sigmas : float, default=5.0
        A buffered bearing further than this many sigmas from the intersection of the others is a wrong
        reading: trimmed (worst first, at most a quarter of the rays), counted in ``n_rejected_init``.
    floor_sigmas : tuple of 3 floats, default=(1e-3, 1e-3, 1e-3)
        Added in quadrature to every between-factor (m, m, rad).

    Attributes (after :meth:`run`)
    ------------------------------
    online_trajectory_ : Trajectory, at the odometry time stamps: each keyframe as estimated by the first
        re-solve that contains it (which has seen up to ``solve_every_s`` of later data).
    causal_trajectory_ : Trajectory, strictly causal: each keyframe as known before that re-solve (the
        previous solution with the odometry composed on), what the robot knew at that time.
    node_trajectory_ : Trajectory, smoothed keyframe poses; node_covs_ (N, 3, 3) their marginals.
    graph_ : the final factor graph (keyframe poses, landmark slots and ids, bearing factor arrays).
    between_ : BetweenFactors, the odometry factors.
    n_nodes_, n_solves_, n_iterations_ : int
    solve_s_ : list of float, wall time of each online re-solve.
    final_solve_s_, covariance_s_ : float
    """

    def __init__(
        self,
        *,
        bearing_sigma_rad: float = 0.01,
        motion: MotionModel | None = None,
        keyframe_dt_s: float = 0.5,
        loss: str = "huber",
        loss_scale: float = 1.345,
        solve_every_s: float = 5.0,
        online_iterations: int = 2,
        max_iterations: int = 30,
        tolerance: float = 1e-6,
        init_min_sightings: int = 3,
        init_min_parallax_deg: float = 3.0,
        init_max_relative_sigma: float = 0.1,
        init_min_baseline_m: float = 0.3,
        init_min_depth_m: float = 0.5,
        init_max_range_m: float = 15.0,
        init_max_rms_m: float = 0.3,
        init_max_buffer: int = 200,
        init_gate_sigmas: float = 5.0,
        floor_sigmas: tuple[float, float, float] = (1e-3, 1e-3, 1e-3),
    ) -> None:
        self.bearing_sigma_rad = bearing_sigma_rad
        self.motion = motion
        self.keyframe_dt_s = keyframe_dt_s
        self.loss = loss
        self.loss_scale = loss_scale
        self.solve_every_s = solve_every_s
        self.online_iterations = online_iterations
        self.max_iterations = max_iterations
        self.tolerance = tolerance
        self.init_min_sightings = init_min_sightings
        self.init_min_parallax_deg = init_min_parallax_deg
        self.init_max_relative_sigma = init_max_relative_sigma
        self.init_min_baseline_m = init_min_baseline_m
        self.init_min_depth_m = init_min_depth_m
        self.init_max_range_m = init_max_range_m
        self.init_max_rms_m = init_max_rms_m
        self.init_max_buffer = init_max_buffer
        self.init_gate_sigmas = init_gate_sigmas
        self.floor_sigmas = floor_sigmas
        self._validate()

    def _validate(self) -> None:
        for name in (
            "bearing_sigma_rad", "keyframe_dt_s", "loss_scale", "solve_every_s", "tolerance",
            "init_min_parallax_deg", "init_max_relative_sigma", "init_min_baseline_m", "init_min_depth_m",
            "init_max_range_m", "init_max_rms_m", "init_gate_sigmas",
        ):
            check_positive(name, getattr(self, name))
        if self.loss not in LOSSES:
            raise ConfigError(f"loss ({self.loss!r}) must be one of: {', '.join(LOSSES)}")
        for name in ("online_iterations", "max_iterations"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 0:
                raise ConfigError(f"{name} ({value!r}) must be an integer >= 0")
        if not 2 <= self.init_min_sightings <= self.init_max_buffer:
            raise ConfigError(
                f"init_min_sightings ({self.init_min_sightings}) must be >= 2 and <= init_max_buffer "
                f"({self.init_max_buffer})"
            )
        if len(self.floor_sigmas) != 3:
            raise ConfigError(f"floor_sigmas ({self.floor_sigmas!r}) must have 3 values")
        for value in self.floor_sigmas:
            check_positive("floor_sigmas", value)

    # ------------------------------------------------------------------------------ entry point
    def run(
        self,
        odometry: OdometryLog,
        obs_t_s: ArrayLike,
        obs_ids: ArrayLike,
        obs_bearing_rad: ArrayLike,
        *,
        start_pose: ArrayLike,
        start_cov: ArrayLike,
        rng: np.random.Generator | None = None,
    ) -> SlamResult:
        """Estimate the trajectory and the map from odometry and time-stamped bearings.

        The same inputs as :meth:`visnav.slam.BearingOnlySlam.run` (``rng`` is accepted for that
        interface and unused: the smoother draws nothing). The trajectory comes back at the odometry
        time stamps (each keyframe pose composed with the odometry to the later stamps), with the pose
        marginal covariances; landmarks carry their marginal covariances.
        """
        wall0 = time.perf_counter()
        t_obs, ids, bearings = self._check_inputs(odometry, obs_t_s, obs_ids, obs_bearing_rad)
        start = np.asarray(start_pose, dtype=float).reshape(-1)
        start_c = np.asarray(start_cov, dtype=float)
        if start.shape != (3,) or start_c.shape != (3, 3) or not np.all(np.isfinite(start)):
            raise ConfigError(
                f"start pose must be finite (3,) and its cov (3, 3), got {start.shape}, {start_c.shape}"
            )
        try:
            self._w_prior = np.linalg.inv(np.linalg.cholesky(start_c))
        except np.linalg.LinAlgError:
            raise ConfigError("start_cov must be symmetric positive definite") from None
        self._prior = start
        motion = self.motion if self.motion is not None else RateOdometryModel()
        stats = SlamStats(n_observations=int(t_obs.size))
        t0, t_end = float(odometry.t_s[0]), float(odometry.t_s[-1])
        finite = np.isfinite(bearings)
        inside = (t_obs >= t0) & (t_obs <= t_end)
        stats.n_rejected_invalid = int(np.count_nonzero(~finite))
        stats.n_outside_odometry = int(np.count_nonzero(~inside & finite))
        keep = finite & inside
        t_obs, ids, bearings = t_obs[keep], ids[keep], bearings[keep]
        grid = np.arange(t0, t_end, self.keyframe_dt_s)
        t_nodes = np.unique(np.concatenate([grid, t_obs, [t_end]]))
        btw = odometry_between_factors(odometry, t_nodes, motion, floor_sigmas=self.floor_sigmas)
        node_of = np.searchsorted(t_nodes, t_obs)
        self.between_ = btw

        g = _Graph(
            poses=np.zeros((t_nodes.size, 3)), n_active=1, landmarks=np.zeros((0, 2)), landmark_ids=[],
            f_pose=np.zeros(0, np.int64), f_lm=np.zeros(0, np.int64), f_z=np.zeros(0),
        )
        g.poses[0] = start
        online = np.zeros_like(g.poses)
        online[0] = start
        causal = online.copy()
        buffers: dict[int, list[tuple[int, float]]] = {}
        self.solve_s_: list[float] = []
        self.n_iterations_ = 0
        n_dropped = 0
        ends = np.append(np.arange(t0 + self.solve_every_s, t_end, self.solve_every_s), t_end)
        obs_done = 0
        n_recorded = 1  # keyframes whose causal estimate is recorded
        self._lambda = 1e-4
        self._n_trimmed = 0
        for t_chunk in ends:
            ts = time.perf_counter()
            n_new = int(np.searchsorted(t_nodes, t_chunk, side="right"))
            self._append_nodes(g, btw, n_new)
            causal[n_recorded:n_new] = g.poses[n_recorded:n_new]  # what the robot knows before the solve
            n_obs = int(np.searchsorted(t_obs, t_chunk, side="right"))
            n_dropped += self._add_bearings(
                g, buffers, node_of[obs_done:n_obs], ids[obs_done:n_obs], bearings[obs_done:n_obs]
            )
            touched = set(ids[obs_done:n_obs].tolist())
            obs_done = n_obs
            self._initialise_landmarks(g, buffers, touched, float(t_chunk))
            self._optimise(g, btw, self.online_iterations)
            online[n_recorded : g.n_active] = g.poses[n_recorded : g.n_active]
            n_recorded = g.n_active
            self.solve_s_.append(time.perf_counter() - ts)
        tf = time.perf_counter()
        self._optimise(g, btw, self.max_iterations, converge=True)
        self.final_solve_s_ = time.perf_counter() - tf
        tc = time.perf_counter()
        pose_cov, lm_cov, r_final = self._marginals(g, btw)
        self.covariance_s_ = time.perf_counter() - tc

        traj, covs = self._at_odometry_times(odometry, t_nodes, btw, g.poses, pose_cov)
        self.online_trajectory_, _ = self._at_odometry_times(odometry, t_nodes, btw, online, None)
        self.causal_trajectory_, _ = self._at_odometry_times(odometry, t_nodes, btw, causal, None)
        self.node_trajectory_ = Trajectory(t_nodes, g.poses)
        self.node_covs_ = pose_cov
        self.graph_ = g
        self.n_nodes_ = int(t_nodes.size)
        self.n_solves_ = len(self.solve_s_)
        outlier = np.abs(r_final) > 3.0
        stats.n_rejected_gate = int(np.count_nonzero(outlier))
        stats.n_updates = int(g.f_z.size - stats.n_rejected_gate)
        stats.n_rejected_init = int(sum(len(b) for b in buffers.values()) + n_dropped + self._n_trimmed)
        stats.n_registered = len(g.landmark_ids)
        stats.update_us = [1e6 * s for s in self.solve_s_]
        stats.nis = list(np.square(r_final[~outlier]))
        counts = np.bincount(g.f_lm, minlength=len(g.landmark_ids))
        landmarks = {
            lid: LandmarkEstimate(
                lid, g.landmarks[j].copy(), lm_cov[j], g.registered_t_s[lid], int(counts[j]), "point"
            )
            for j, lid in enumerate(g.landmark_ids)
        }
        self.n_pending_ = len(buffers)
        return SlamResult(
            trajectory=traj,
            pose_covs=covs,
            landmarks=landmarks,
            pending=self._pending(g, buffers),
            stats=stats,
            init_mode="smoother",
            wall_time_s=time.perf_counter() - wall0,
            robot_extra=np.zeros((len(traj), 0)),
        )

    # ------------------------------------------------------------------------------ input
    @staticmethod
    def _check_inputs(
        odometry: OdometryLog, obs_t_s: ArrayLike, obs_ids: ArrayLike, obs_bearing_rad: ArrayLike
    ) -> tuple[FloatArray, IntArray, FloatArray]:
        t_obs = np.asarray(obs_t_s, dtype=float).reshape(-1)
        ids = np.asarray(obs_ids).reshape(-1).astype(np.int64)
        bearings = np.asarray(obs_bearing_rad, dtype=float).reshape(-1)
        if not (t_obs.shape == ids.shape == bearings.shape):
            raise ConfigError(
                f"observation arrays differ in length: {t_obs.shape}, {ids.shape}, {bearings.shape}"
            )
        if not np.all(np.isfinite(t_obs)):
            raise ConfigError("observation times must be finite")
        if t_obs.size > 1 and np.any(np.diff(t_obs) < 0):
            i = int(np.argmax(np.diff(t_obs) < 0))
            raise ConfigError(
                f"observation times must be non-decreasing (t[{i}]={t_obs[i]}, t[{i + 1}]={t_obs[i + 1]})"
            )
        if len(odometry) < 2:
            raise ConfigError(f"odometry has {len(odometry)} samples; need at least 2")
        return t_obs, ids, bearings

    # ------------------------------------------------------------------------------ graph growth
    @staticmethod
    def _append_nodes(g: _Graph, btw: BetweenFactors, n_new: int) -> None:
        """New keyframes ``n_active..n_new-1``: the odometry composed onto the last estimate."""
        a = g.n_active
        if n_new <= a:
            return
        delta = relative(btw.dead_reckoning[a - 1], btw.dead_reckoning[a:n_new])
        g.poses[a:n_new] = compose(g.poses[a - 1], delta)
        g.n_active = n_new

    def _add_bearings(
        self, g: _Graph, buffers: dict[int, list[tuple[int, float]]], nodes: IntArray, ids: IntArray,
        z: FloatArray,
    ) -> int:
        """Bearings to mapped landmarks become factors; the others wait in their landmark's buffer."""
        slot = {lid: j for j, lid in enumerate(g.landmark_ids)}
        lm = np.array([slot.get(int(i), -1) for i in ids], dtype=np.int64)
        known = lm >= 0
        g.f_pose = np.concatenate([g.f_pose, nodes[known]])
        g.f_lm = np.concatenate([g.f_lm, lm[known]])
        g.f_z = np.concatenate([g.f_z, z[known]])
        dropped = 0
        for k, i, b in zip(nodes[~known].tolist(), ids[~known].tolist(), z[~known].tolist(), strict=True):
            buf = buffers.setdefault(int(i), [])
            buf.append((k, b))
            if len(buf) > self.init_max_buffer:
                buf.pop(0)
                dropped += 1
        return dropped

    def _initialise_landmarks(
        self, g: _Graph, buffers: dict[int, list[tuple[int, float]]], touched: set[int], t_s: float
    ) -> None:
        """Triangulate the buffered rays of the touched landmarks; a good intersection enters the graph
        with all its buffered bearings that agree with it (the others are counted and dropped)."""
        for lid in sorted(touched & set(buffers)):
            buf = buffers[lid]
            if len(buf) < self.init_min_sightings:
                continue
            nodes = np.array([k for k, _ in buf], dtype=np.int64)
            z = np.array([b for _, b in buf])
            keep, x = self._triangulate_trimmed(g.poses[nodes], z)
            if keep is None:
                continue
            self._n_trimmed += int(np.count_nonzero(~keep))
            nodes, z = nodes[keep], z[keep]
            j = len(g.landmark_ids)
            g.landmark_ids.append(lid)
            g.landmarks = np.vstack([g.landmarks, x[None]])
            g.f_pose = np.concatenate([g.f_pose, nodes])
            g.f_lm = np.concatenate([g.f_lm, np.full(nodes.size, j, np.int64)])
            g.f_z = np.concatenate([g.f_z, z])
            g.registered_t_s[lid] = t_s
            del buffers[lid]

    def _triangulate_trimmed(
        self, poses: FloatArray, z: FloatArray
    ) -> tuple[NDArray[np.bool_] | None, FloatArray]:
        """Ray intersection with the worst rays trimmed while a bearing residual exceeds
        ``init_gate_sigmas`` (at most a quarter of the rays: wrong identities in the buffer); returns
        ``(inlier mask, point)`` if the intersection passes every initialisation test, else ``(None, .)``."""
        keep = np.ones(z.size, dtype=bool)
        max_trim = z.size // 4
        while True:
            x, parallax, rms, depths = triangulate_bearings(poses[keep], z[keep])
            if not np.all(np.isfinite(x)):
                return None, x
            r, _, _ = bearing_error(poses, np.broadcast_to(x, (z.size, 2)), z)
            r = np.where(keep, np.abs(r) / self.bearing_sigma_rad, -1.0)
            worst = int(np.argmax(r))
            if r[worst] <= self.init_gate_sigmas:
                break
            if np.count_nonzero(~keep) >= max_trim or np.count_nonzero(keep) <= self.init_min_sightings:
                return None, x
            keep[worst] = False
        p, zk = poses[keep], z[keep]
        ok = (
            parallax >= math.radians(self.init_min_parallax_deg)
            and self._relative_sigma(p, zk, depths) <= self.init_max_relative_sigma
            and rms <= self.init_max_rms_m
            and bool(np.all(depths >= self.init_min_depth_m))
            and bool(np.all(depths <= self.init_max_range_m))
            and float(np.max(np.ptp(p[:, :2], axis=0))) >= self.init_min_baseline_m
        )
        return (keep if ok else None), x

    def _pending(
        self, g: _Graph, buffers: dict[int, list[tuple[int, float]]]
    ) -> dict[int, tuple[FloatArray, FloatArray]]:
        """Landmarks never initialised: the intersection of their buffered rays from the final poses and
        its covariance from the ray geometry (see :meth:`_relative_sigma`), where the rays intersect."""
        out = {}
        for lid, buf in sorted(buffers.items()):
            if len(buf) < 2:
                continue
            poses = g.poses[np.array([k for k, _ in buf], dtype=np.int64)]
            z = np.array([b for _, b in buf])
            x, _, _, depths = triangulate_bearings(poses, z)
            if not np.all(np.isfinite(x)):
                continue
            info = self._ray_information(poses, z, depths)
            if np.linalg.eigvalsh(info)[0] > 0:
                out[lid] = (x, np.asarray(np.linalg.inv(info), dtype=float))
        return out

    def _ray_information(self, poses: FloatArray, z: FloatArray, depths: FloatArray) -> FloatArray:
        """``sum_j P_j / (sigma d_j)^2`` (2, 2): the information of bearing rays about their intersection."""
        ang = poses[:, 2] + z
        u = np.column_stack([np.cos(ang), np.sin(ang)])
        d = np.maximum(np.abs(depths), self.init_min_depth_m)
        P = np.eye(2)[None] - u[:, :, None] * u[:, None, :]
        return np.einsum("mij,m->ij", P, 1.0 / (self.bearing_sigma_rad * d) ** 2)

    def _relative_sigma(self, poses: FloatArray, z: FloatArray, depths: FloatArray) -> float:
        """Largest standard deviation of a ray intersection over its median depth.

        Each ray constrains the point across itself with information ``P_j / (sigma d_j)^2``
        (``P_j = I - u_j u_j^T``, ``d_j`` the depth along it): ``cov = (sum_j P_j / (sigma d_j)^2)^-1``.
        """
        eig = np.linalg.eigvalsh(self._ray_information(poses, z, depths))
        if eig[0] <= 0:
            return math.inf
        d = np.maximum(np.abs(depths), self.init_min_depth_m)
        return float(np.sqrt(1.0 / eig[0]) / np.median(d))

    # ------------------------------------------------------------------------------ linearisation
    def _linearise(
        self, poses: FloatArray, lms: FloatArray, g: _Graph, btw: BetweenFactors
    ) -> tuple[sp.csr_matrix, FloatArray, FloatArray]:
        """Whitened, robust-weighted residuals ``r`` and sparse Jacobian ``J`` of the active graph; also
        the bearing residuals in sigmas (before weighting). Rows: prior (3), between (3 each), bearings."""
        n, n_lm = poses.shape[0], lms.shape[0]
        e0 = poses[0] - self._prior
        e0[2] = wrap_angle(e0[2])
        r0 = self._w_prior @ e0
        e, j_a, j_b = between_error(poses[:-1], poses[1:], btw.z[: n - 1])
        W = btw.sqrt_info[: n - 1]
        r_btw = np.einsum("kij,kj->ki", W, e).ravel()
        jw_a = W @ j_a
        jw_b = W @ j_b
        eb, j_r, j_l = bearing_error(poses[g.f_pose], lms[g.f_lm], g.f_z)
        r_z = eb / self.bearing_sigma_rad
        w, _ = robust_weights(r_z, self.loss, self.loss_scale)
        sw = np.sqrt(w) / self.bearing_sigma_rad
        k = n - 1
        m = g.f_z.size
        # COO assembly: prior 3x3, between 3x6 per factor, bearing 1x5 per factor
        rows_p, cols_p = np.repeat(np.arange(3), 3), np.tile(np.arange(3), 3)
        base = 3 + 3 * np.arange(k)
        rows_b = np.repeat(base[:, None] + np.arange(3)[None], 6, axis=1)  # (k, 18): row i repeated 6 x
        col_a = 3 * np.arange(k)
        cols_b = np.concatenate(
            [col_a[:, None] + np.arange(3)[None], col_a[:, None] + 3 + np.arange(3)[None]], axis=1
        )  # (k, 6)
        cols_b = np.tile(cols_b, 3)  # (k, 18) matching rows_b's order
        vals_b = np.concatenate([jw_a, jw_b], axis=2).reshape(k, 18)
        rz = 3 + 3 * k + np.arange(m)
        rows_z = np.repeat(rz, 5)
        cols_z = np.column_stack(
            [3 * g.f_pose[:, None] + np.arange(3)[None], 3 * n + 2 * g.f_lm[:, None] + np.arange(2)[None]]
        ).ravel()
        vals_z = (np.column_stack([j_r, j_l]) * sw[:, None]).ravel()
        rows = np.concatenate([rows_p, rows_b.ravel(), rows_z])
        cols = np.concatenate([cols_p, cols_b.ravel(), cols_z])
        vals = np.concatenate([self._w_prior.ravel(), vals_b.ravel(), vals_z])
        J = sp.csr_matrix((vals, (rows, cols)), shape=(3 + 3 * k + m, 3 * n + 2 * n_lm))
        r = np.concatenate([r0, r_btw, np.sqrt(w) * r_z])
        return J, r, r_z

    def _cost(self, poses: FloatArray, lms: FloatArray, g: _Graph, btw: BetweenFactors) -> float:
        n = poses.shape[0]
        e0 = poses[0] - self._prior
        e0[2] = wrap_angle(e0[2])
        r0 = self._w_prior @ e0
        e, _, _ = between_error(poses[:-1], poses[1:], btw.z[: n - 1])
        r_btw = np.einsum("kij,kj->ki", btw.sqrt_info[: n - 1], e)
        eb, _, _ = bearing_error(poses[g.f_pose], lms[g.f_lm], g.f_z)
        _, rho = robust_weights(eb / self.bearing_sigma_rad, self.loss, self.loss_scale)
        return float(0.5 * r0 @ r0 + 0.5 * np.sum(r_btw * r_btw) + np.sum(rho))

    # ------------------------------------------------------------------------------ inference
    def _optimise(self, g: _Graph, btw: BetweenFactors, iterations: int, *, converge: bool = False) -> None:
        """Levenberg-Marquardt (IRLS for the robust loss) on the active graph, in place."""
        n = g.n_active
        poses, lms = g.poses[:n].copy(), g.landmarks.copy()
        lam = self._lambda
        cost = self._cost(poses, lms, g, btw)
        for _ in range(iterations):
            J, r, _ = self._linearise(poses, lms, g, btw)
            H = (J.T @ J).tocsr()
            grad = J.T @ r
            d = H.diagonal()
            improved = False
            for _try in range(8):
                try:
                    lu = ArrowSolver(H + sp.diags(lam * np.maximum(d, 1e-9)), 3 * n)
                except np.linalg.LinAlgError:  # not positive definite: damp harder
                    lam *= 10.0
                    continue
                dx = -lu.solve(grad)
                new_poses = poses + dx[: 3 * n].reshape(n, 3)
                new_poses[:, 2] = wrap_angle(new_poses[:, 2])
                new_lms = lms + dx[3 * n :].reshape(-1, 2)
                new_cost = self._cost(new_poses, new_lms, g, btw)
                if np.isfinite(new_cost) and new_cost <= cost:
                    improved = True
                    break
                lam *= 10.0
            self.n_iterations_ += 1
            if not improved:
                break
            step = float(np.max(np.abs(dx))) if dx.size else 0.0
            rel = (cost - new_cost) / max(cost, 1e-300)
            poses, lms, cost = new_poses, new_lms, new_cost
            lam = max(lam / 10.0, 1e-9)
            if converge and (rel < self.tolerance or step < self.tolerance):
                break
        self._lambda = lam
        g.poses[:n], g.landmarks = poses, lms

    # ------------------------------------------------------------------------------ covariances
    def _marginals(self, g: _Graph, btw: BetweenFactors) -> tuple[FloatArray, FloatArray, FloatArray]:
        """Pose (N, 3, 3) and landmark (L, 2, 2) marginal covariances from ``H = J^T J`` (module notes);
        also the final bearing residuals in sigmas."""
        n, n_lm = g.n_active, len(g.landmark_ids)
        J, _, r_z = self._linearise(g.poses[:n], g.landmarks, g, btw)
        H = (J.T @ J).tocsr()
        npv = 3 * n
        A = H[:npv, :npv]
        idx = np.arange(n)
        r3 = 3 * idx[:, None, None] + np.arange(3)[None, :, None]
        c3 = 3 * idx[:, None, None] + np.arange(3)[None, None, :]
        rr, cc = np.broadcast_arrays(r3, c3)
        diag = np.asarray(A[rr.ravel(), cc.ravel()]).reshape(n, 3, 3)
        if n > 1:
            ru, cu = np.broadcast_arrays(r3[:-1], c3[:-1] + 3)
            upper = np.asarray(A[ru.ravel(), cu.ravel()]).reshape(n - 1, 3, 3)
        else:
            upper = np.zeros((0, 3, 3))
        pose_cov = block_tridiagonal_inverse_blocks(diag, upper)
        lm_cov = np.zeros((n_lm, 2, 2))
        if n_lm:
            arrow = ArrowSolver(H, npv)
            AinvB = arrow.A_inv_B
            S_inv = np.linalg.inv(arrow.S)
            S_inv = 0.5 * (S_inv + S_inv.T)
            lm_cov = np.array([S_inv[2 * j : 2 * j + 2, 2 * j : 2 * j + 2] for j in range(n_lm)])
            Wp = AinvB.reshape(n, 3, 2 * n_lm)
            pose_cov = pose_cov + np.einsum("nia,ab,njb->nij", Wp, S_inv, Wp)
        return pose_cov, lm_cov, r_z

    # ------------------------------------------------------------------------------ output
    @staticmethod
    def _at_odometry_times(
        odometry: OdometryLog, t_nodes: FloatArray, btw: BetweenFactors, node_poses: FloatArray,
        node_cov: FloatArray | None,
    ) -> tuple[Trajectory, FloatArray]:
        """Keyframe poses composed with the odometry to every odometry stamp; covariances transported
        (``J P J^T`` with the compose Jacobian) plus the elapsed fraction of the segment's odometry
        covariance."""
        dead = integrate_odometry(odometry)
        t = dead.t_s
        k = np.clip(np.searchsorted(t_nodes, t, side="right") - 1, 0, t_nodes.size - 1)
        delta = relative(btw.dead_reckoning[k], dead.poses)
        poses = compose(node_poses[k], delta)
        traj = Trajectory(t, poses)
        if node_cov is None:
            return traj, np.zeros((0, 3, 3))
        lever = poses[:, :2] - node_poses[k, :2]
        Jc = np.repeat(np.eye(3)[None], t.size, axis=0)
        Jc[:, 0, 2], Jc[:, 1, 2] = -lever[:, 1], lever[:, 0]
        covs = np.einsum("nij,njk,nlk->nil", Jc, node_cov[k], Jc)
        seg = np.minimum(k, btw.cov.shape[0] - 1)
        span = np.diff(t_nodes)[seg]
        frac = np.where(k < t_nodes.size - 1, (t - t_nodes[k]) / span, 0.0)
        c, s = np.cos(node_poses[k, 2]), np.sin(node_poses[k, 2])
        R = np.zeros((t.size, 3, 3))
        R[:, 0, 0], R[:, 0, 1], R[:, 1, 0], R[:, 1, 1], R[:, 2, 2] = c, -s, s, c, 1.0
        covs = covs + frac[:, None, None] * np.einsum("nij,njk,nlk->nil", R, btw.cov[seg], R)
        return traj, covs

    def get_params(self) -> dict[str, Any]:
        """The configuration (the keyword arguments of ``__init__``)."""
        import inspect

        names = inspect.signature(type(self).__init__).parameters
        return {name: getattr(self, name) for name in names if name != "self"}
