"""Bearing-only SLAM by incremental smoothing: nonlinear least squares over keyframe poses and landmarks.

Where the EKF of the URAI 2006 paper (:class:`visnav.slam.BearingOnlySlam`) linearises each bearing
once, at the estimate of the moment, and then forgets the poses it came from, this estimator keeps
the keyframe poses of a sliding window (or of the whole run) and re-linearises their factors at every
solve (a factor graph in the sense of Dellaert and Kaess, "Factor graphs for robot perception", 2017),
with NumPy and ``scipy.sparse`` only.

The problem
-----------
Variables: keyframe poses ``X_k = [x, y, theta]`` (nodes every ``keyframe_dt_s`` and at every bearing
time stamp) and landmark points ``l_j = [x, y]``. Minimise::

    |W_0 (X_0 - x_start)|^2 + sum_k |W_k (relative(X_k, X_k+1) - z_k)|^2
        + sum_i 2 rho((h(X_k(i), l_j(i)) - z_i) / sigma)
        + sum_j ((1 / |l_j - p_a(j)| - rho_init) / sigma_rho)^2

* the start prior (``start_cov``) fixes the gauge (the map frame), as the EKF's known start does;
* odometry between-factors (:func:`visnav.slam.factors.odometry_between_factors`): the odometry
  integrated between node times (Eq. 4-7), covariance from the motion model's ``Q`` propagated as the
  EKF predicts (Eq. 5-6);
* bearing factors (:func:`visnav.slam.factors.bearing_error`): the paper's ``h`` (Eq. 8-10), its
  Jacobians (Eq. 15-17) and noise ``sigma`` (the ``R`` of Eq. 14), with a robust loss ``rho`` (Huber or
  Cauchy, threshold ``loss_scale`` sigmas) so a wrong identity cannot pull the map;
* one inverse-depth prior per landmark (:func:`visnav.slam.factors.inverse_depth_prior_error`): the
  inverse of its distance from ``p_a``, the keyframe it was first seen from, is
  ``N(rho_init, sigma_rho^2)``, the prior of the EKF's undelayed inverse-depth landmarks (Civera,
  Davison and Montiel, IEEE T-RO 2008).

Landmarks enter undelayed
-------------------------
A landmark joins the graph as soon as ``init_consensus`` (3) of its bearings agree with one point or
one direction (a guard against a wrong identity placing it), on the first ray at the depth
``1 / rho_init``, with those bearings. No baseline is needed. Its bearings constrain the poses from then
on, even while its depth is unknown: two bearings to one landmark from one place fix the heading change
between them, whatever the depth. A delayed initialisation (waiting until the rays intersect with
enough baseline) throws that away: on a robot that turns on the spot next to the start while its
odometry slips, the only landmarks in view have no baseline, so the heading drift goes uncorrected, the
rest of the map is built rotated, and when those landmarks are seen again minutes later the early
bearings disagree with everything else and are trimmed or down-weighted (MRCLAM, issue 12). The depth
prior is what keeps such a landmark determined; once bearings with parallax arrive it is outweighed.

Validation gate
---------------
A bearing to a landmark already in the graph enters only if its innovation at the last solution (the
odometry since composed on) passes a ``chi^2_1`` test against ``sigma^2 + J_x Sigma_x J_x^T +
J_l Sigma_l J_l^T``, the EKF's innovation gate with the marginals of the last re-solve (newest pose and
landmarks, one banded solve). Wrong identities are refused before they pull the window: a Huber loss
bounds their influence but keeps it, and in a window held by a linear marginal prior a few of them
(MRCLAM's barcode misreads, up to pi off) turn the estimate. If the map itself is off (a loop closed
after unmodelled slip: the covariance is then too small to gate by), the landmark is refused again and
again with bearings that agree with one point; after ``gate_release_after`` of them they are admitted.

Online operation: fixed lag with marginalisation
------------------------------------------------
The data are processed in time order. Every ``solve_every_s`` seconds of data the new keyframes are
appended (initialised by composing the odometry onto the last estimate), the new bearings join as
factors (new landmarks as above), and ``online_iterations`` Levenberg-Marquardt iterations re-solve
the window, warm-started from the previous solution. With ``window_s`` set, the keyframes older than
``window_s`` before the newest are then marginalised out: the factors that touch them are linearised
at the current estimate, ``H = J^T J`` over ``[old poses o, separator s]`` (``s``: the first kept pose
and every landmark they involve) and the Schur complement ``H_ss - H_so H_oo^-1 H_os`` (with the
gradient's ``g_s - H_so H_oo^-1 g_o``) becomes a Gaussian prior on ``s`` (a dense factor, linear about
that estimate; see below for how it follows the estimate). Landmarks stay in the state, so the
cost of a re-solve depends on the window and the number of landmarks, not on the length of the run.
The conditional of the marginalised poses, ``delta_o = -H_oo^-1 (g_o + H_os delta_s)``, is kept, and at
the end the final estimate of the window is propagated back through these conditionals (as a
square-root smoother's back-substitution, or iSAM2's Bayes tree, recovers the whole trajectory): every
keyframe then has its smoothed estimate and marginal covariance, linearised where it left the window.
``window_s=None`` keeps every keyframe and re-solves the whole graph (the batch solve, for comparison).

A prior that cannot observe the map's rotation
----------------------------------------------
Odometry and bearings are relative: moving the whole map and trajectory (along x, along y, or a
rotation) changes none of them, and only the start prior fixes where the map lies. The marginal prior
holds that start information, plus a great deal of information on the map's shape, all linear about
``x_lin``, where it was formed. Once the estimate has moved on from ``x_lin``, a move of the whole
map *at the current estimate* is no longer a direction the prior's shape information ignores (the
rotation's tangent at a landmark depends on where the landmark is, and in inverse depth about a fixed
centre so does the translation's): the prior then seems to measure the map's rotation, the relative
factors of the window pull on it through the prior, and the map turns away from where the start put
it (the inconsistency of fixed-lag smoothers and EKF-SLAM: Huang, Mourikis and Roumeliotis,
"Observability-based rules for designing consistent EKF SLAM estimators", IJRR 2010; Leutenegger et
al., OKVIS, IJRR 2015). Measured on a recorded hour of the room (tune data), without the remedy below:
up to 10 minutes in the fixed lag's online heading error is the batch's, then it steps up to 0.74-0.86
deg and stays there, while the batch's is 0.51-0.66 deg; final ATE 1.63x the batch's
(``benchmarks/smoother_heading_drift.py``; with the remedy 0.38-0.49 deg and 0.91x).

Two remedies are known. First-estimate Jacobians (evaluate every factor on a prior variable at the
value it had when it first entered the prior: Huang, Mourikis and Roumeliotis's FEJ-EKF, ISER 2008;
OKVIS's marginalisation) keep the directions consistent but freeze the landmarks' Jacobians where they were
after ``window_s``: on MRCLAM, where the map after 3 minutes is off by metres, that bent the map (robot 1,
aligned ATE 0.14 m -> 2.2 m freezing every landmark, 0.27 m freezing only those located to half their
distance). Here, with ``gauge_consistent_prior`` (the default), the prior is
instead re-expanded about the current estimate before every re-solve and marginalisation,
``J' = J + J (N_lin - N) (N^T H N)^-1 N^T H`` (``H = J^T J``) with ``N``, ``N_lin`` the tangents of
moving the whole map at the current estimate and at ``x_lin``: ``J' N = J N_lin``, so the prior holds
exactly the start information on those moves, its information on the map's shape is unchanged, every
factor is linearised at the current estimate, and nothing is frozen (the observability constraint of
Huang et al.'s OC-EKF, applied to the marginal prior). Fixed lag over batch ATE with it: 0.91 on the
recorded room, 0.97-1.05 on MRCLAM Dataset 6 robots 1-5 (1.63 and 0.83-1.16 without;
``benchmarks/slam_smoother_cost.py``).

The pose of each keyframe right after the first solve that contains it is the online estimate
(``online_trajectory_``, delay at most ``solve_every_s``), the one before it the strictly causal
estimate (``causal_trajectory_``: the last solution and the odometry since); at the end the window is
solved to convergence (the smoothed estimate, :class:`~visnav.slam.ekf_slam.SlamResult`).

Inference and covariances
-------------------------
Levenberg-Marquardt on the normal equations ``(J^T J + lambda diag) dx = -J^T r``, the robust loss by
iteratively re-weighted least squares, the sparse Jacobian assembled from COO index arrays for all
factors at once. With poses ``P`` and landmarks ``L``, ``H = [[A, B], [B^T, C]]`` and ``A`` block
tridiagonal (odometry couples consecutive poses only; the marginal prior adds to the first pose's
block), the system is solved by the landmarks' Schur complement (:class:`ArrowSolver`); the landmark
marginals are ``S^-1 = (C - B^T A^-1 B)^-1`` and the pose marginals the diagonal blocks of
``A^-1 + (A^-1 B) S^-1 (A^-1 B)^T``, ``A^-1``'s from the block-tridiagonal recursion (the
Rauch-Tung-Striebel pattern); those of marginalised poses come from the conditionals,
``Sigma_o = H_oo^-1 + K Sigma_s K^T`` with ``K = -H_oo^-1 H_os``.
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
from visnav.slam.factors import (
    BetweenFactors,
    between_error,
    inverse_depth_bearing_error,
    inverse_depth_points,
    odometry_between_factors,
)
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

    def newest_and_landmark_marginals(self) -> tuple[FloatArray, FloatArray]:
        """The marginal covariance of the last pose (3 x 3) and the landmarks' joint (2L x 2L):
        ``S^-1`` and ``A^-1_nn + W_n S^-1 W_n^T`` with ``W = A^-1 B`` (one banded solve, O(N))."""
        m = self._m
        e = np.zeros((m, 3))
        e[-3:] = np.eye(3)
        a_inv_nn = cho_solve_banded((self._chol, False), e)[-3:]
        if self._S_chol is None:
            return a_inv_nn, np.zeros((0, 0))
        s_inv = cho_solve(self._S_chol, np.eye(self.S.shape[0]))
        w = self.A_inv_B[-3:]
        return a_inv_nn + w @ s_inv @ w.T, s_inv

    def solve(self, b: FloatArray) -> FloatArray:
        m = self._m
        y = cho_solve_banded((self._chol, False), b[:m])
        if self._S_chol is None:
            return y
        x_l = cho_solve(self._S_chol, b[m:] - self._B.T @ y)
        return np.concatenate([y - self.A_inv_B @ x_l, x_l])


def _arrow_for_covariance(H: sp.spmatrix, n_pose_vars: int) -> ArrowSolver:
    """:class:`ArrowSolver` of an information matrix, nudged by ``1e-9`` of its diagonal when a landmark
    its bearings do not determine (e.g. one on its centre) leaves it singular."""
    try:
        return ArrowSolver(H, n_pose_vars)
    except np.linalg.LinAlgError:
        return ArrowSolver(H + sp.diags(1e-9 * np.maximum(H.diagonal(), 1e-9)), n_pose_vars)


def _to_world(heading_rad: FloatArray, covs: FloatArray) -> FloatArray:
    """Pose covariances ``(n, 3, 3)`` in the robot frame at ``heading_rad`` (n,) to the world frame."""
    c, s = np.cos(heading_rad), np.sin(heading_rad)
    R = np.zeros((heading_rad.size, 3, 3))
    R[:, 0, 0], R[:, 0, 1], R[:, 1, 0], R[:, 1, 1], R[:, 2, 2] = c, -s, s, c, 1.0
    return np.einsum("nij,njk,nlk->nil", R, covs, R)


@dataclass
class _MarginalPrior:
    """A dense Gaussian factor ``|J (x_s - x_lin) + r0|^2 / 2`` on ``s = [pose node, landmarks lm]``."""

    node: int
    lm: IntArray  # landmark slots
    x_lin: FloatArray  # (3 + 2 len(lm),)
    J: FloatArray  # (r, 3 + 2 len(lm))
    r0: FloatArray  # (r,)


@dataclass
class _Conditional:
    """``x_o = x_lin_o + k0 + K (x_s - x_lin_s)`` for marginalised poses ``first..stop-1`` given
    ``s = [pose stop, landmarks lm]``; ``cov_diag`` the 3 x 3 blocks of ``H_oo^-1``."""

    first: int
    stop: int
    lm: IntArray
    x_lin_o: FloatArray  # (m, 3)
    x_lin_s: FloatArray  # (3 + 2 len(lm),)
    K: FloatArray  # (3m, 3 + 2 len(lm))
    k0: FloatArray  # (3m,)
    cov_diag: FloatArray  # (m, 3, 3)


@dataclass
class _Graph:
    """The factor graph: every keyframe's current value, the window ``[n_first, n_active)`` and its
    factors (bearing factors of window keyframes, the marginal prior), the landmarks."""

    poses: FloatArray  # (N, 3) every keyframe; marginalised ones frozen where they left the window
    n_first: int
    n_active: int
    landmarks: FloatArray  # (L, 2) [phi_rad, rho_per_m] about lm_centre
    landmark_ids: list[int]
    lm_centre: FloatArray  # (L, 2) where each landmark was first seen from (a constant), metres
    f_pose: IntArray  # (M,) window bearing factor -> node
    f_lm: IntArray  # (M,) -> landmark slot
    f_z: FloatArray  # (M,) bearing, rad
    prior: _MarginalPrior | None = None
    conditionals: list[_Conditional] = field(default_factory=list)
    pending: dict[int, list[tuple[int, float]]] = field(default_factory=dict)  # new landmarks' bearings
    n_dropped: int = 0  # their bearings dropped for want of agreement
    n_gated: int = 0  # bearings to landmarks of the graph refused by the validation gate (net of releases)
    gated: dict[int, list[tuple[int, float]]] = field(default_factory=dict)  # refused in a row, per landmark
    gate_node: int = -1  # the keyframe whose marginal `gate_pose_cov` is (the newest solved one)
    gate_pose_cov: FloatArray | None = None
    gate_lm_cov: FloatArray | None = None  # (L, 2, 2) landmark marginals after the last solve
    registered_t_s: dict[int, float] = field(default_factory=dict)
    all_pose: list[IntArray] = field(default_factory=list)  # every bearing factor ever, for the stats
    all_lm: list[IntArray] = field(default_factory=list)
    all_z: list[FloatArray] = field(default_factory=list)


@dataclass
class _Rows:
    """Which factors a linearisation covers: global indices, and the variables' column map."""

    offset: int  # first pose variable (node index)
    n_pose: int  # pose variables offset..offset+n_pose-1
    lm_col: IntArray  # (L,) column of each landmark slot, -1 if not a variable
    n_cols: int
    start: bool
    between: IntArray  # factor k joins nodes k and k + 1
    bearing: IntArray  # indices into the window bearing arrays
    depth: IntArray  # landmark slots whose depth prior is included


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
    online_iterations : int, default=10
        Most LM iterations per online re-solve (it stops on convergence, as the final solve): the window
        must have converged before its oldest keyframes are marginalised, since their information is
        then fixed at that linearisation.
    max_iterations : int, default=30
        LM iterations of the final solve (stops earlier on convergence).
    tolerance : float, default=1e-6
        Convergence: relative cost decrease or largest step component.
    window_s : float or None, default=180.0
        Keyframes older than this before the newest are marginalised (fixed lag, bounded cost);
        ``None`` keeps all of them (batch). A loop closed later than this after the error it corrects
        is corrected only as far as the marginal prior, linear about where it was formed, allows.
    rho_init, sigma_rho : float, default=0.25, 1.0
        Inverse-depth prior of a landmark about the place of its first sighting, 1/m: a 4 m guess that
        allows anything from 0.45 m to infinity within two sigmas (wider than the EKF's 0.25, which
        must also keep its linearisation honest; a smoother re-linearises).
    init_consensus : int, default=3
        Bearings of a new landmark that must agree (one point or one direction, within
        ``init_gate_sigmas`` sigmas) before it enters the graph: a guard against a wrong identity placing
        it. No baseline is needed, so a landmark seen from one place enters after that many bearings.
    init_gate_sigmas : float, default=5.0
    gate_probability : float or None, default=0.999
        Validation gate on a bearing to a landmark already in the graph, as the EKF's innovation gate
        (:class:`~visnav.slam.ekf_slam.BearingSlam`): the bearing enters only if its innovation at the
        last solution (the odometry composed on) is within the ``chi^2_1`` quantile of this probability
        of the innovation variance ``sigma^2 + J_x Sigma_x J_x^T + J_l Sigma_l J_l^T``, with the marginals
        of the last re-solve (the pose's grown by the odometry since). A wrong identity (MRCLAM's
        barcode misreads land up to pi off) is refused before it can pull the window, where the Huber
        loss would leave it a bounded but steady pull. ``None``: no gate.
    gate_release_after : int, default=5
        Refused bearings of one landmark in a row after which they are admitted after all (the robust
        loss still applies), if they agree with one point or direction as a new landmark's must
        (``init_gate_sigmas``); the count is the EKF's ``reseed_after`` (5). A landmark seen again and
        again where the map does not expect it means the map is off, e.g. a loop closed after unmodelled
        slip, whose covariance is then too small to gate by; wrong identities neither persist nor agree.
    register_relative_sigma : float, default=0.5
        A landmark counts as mapped (``registered``) when the largest standard deviation of its marginal
        is at most this fraction of its distance from the place of its first sighting: its bearings, not
        the depth prior, then fix where it is (the prior alone gives ``sigma_rho / rho_init`` = 4). The
        others (seen from one place, or head-on) still constrain the poses.
    floor_sigmas : tuple of 3 floats, default=(1e-3, 1e-3, 1e-3)
        Added in quadrature to every between-factor (m, m, rad).
    gauge_consistent_prior : bool, default=True
        Re-expand the marginal prior about the current estimate with its information on moving the
        whole map held at what it was where the prior was formed (module notes, *A prior that cannot
        observe the map's rotation*). ``False``: the prior stays as formed (linear about ``x_lin``).

    Attributes (after :meth:`run`)
    ------------------------------
    online_trajectory_ : Trajectory, at the odometry time stamps: each keyframe as estimated by the first
        re-solve that contains it (which has seen up to ``solve_every_s`` of later data).
    causal_trajectory_ : Trajectory, strictly causal: each keyframe as known before that re-solve (the
        previous solution with the odometry composed on), what the robot knew at that time.
    node_trajectory_ : Trajectory, smoothed keyframe poses; node_covs_ (N, 3, 3) their marginals.
    graph_ : the final factor graph (keyframe poses, window, landmark slots and ids, bearing factors).
    between_ : BetweenFactors, the odometry factors.
    n_nodes_, n_solves_, n_iterations_, n_marginalised_ : int
    solve_s_ : list of float, wall time of each online step (append, re-solve, marginalise).
    chunk_t_s_ : ndarray, data time at the end of each online step; chunk_keyframes_ : keyframes it added;
        chunk_iterations_ : its LM iterations (the work per step, whatever the machine's load).
    final_solve_s_, covariance_s_, backsubstitution_s_ : float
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
        online_iterations: int = 10,
        max_iterations: int = 30,
        tolerance: float = 1e-6,
        window_s: float | None = 180.0,
        rho_init: float = 0.25,
        sigma_rho: float = 1.0,
        register_relative_sigma: float = 0.5,
        init_consensus: int = 3,
        init_gate_sigmas: float = 5.0,
        gate_probability: float | None = 0.999,
        gate_release_after: int = 5,
        floor_sigmas: tuple[float, float, float] = (1e-3, 1e-3, 1e-3),
        gauge_consistent_prior: bool = True,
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
        self.window_s = window_s
        self.rho_init = rho_init
        self.sigma_rho = sigma_rho
        self.register_relative_sigma = register_relative_sigma
        self.init_consensus = init_consensus
        self.init_gate_sigmas = init_gate_sigmas
        self.gate_probability = gate_probability
        self.gate_release_after = gate_release_after
        self.floor_sigmas = floor_sigmas
        self.gauge_consistent_prior = gauge_consistent_prior
        self._validate()

    def _validate(self) -> None:
        for name in (
            "bearing_sigma_rad",
            "keyframe_dt_s",
            "loss_scale",
            "solve_every_s",
            "tolerance",
            "rho_init",
            "sigma_rho",
            "register_relative_sigma",
            "init_gate_sigmas",
        ):
            check_positive(name, getattr(self, name))
        if self.window_s is not None:
            check_positive("window_s", self.window_s)
        p = self.gate_probability
        if p is not None and not (isinstance(p, float | int) and 0.0 < p < 1.0):
            raise ConfigError(f"gate_probability ({p!r}) must be in (0, 1) or None")
        if self.loss not in LOSSES:
            raise ConfigError(f"loss ({self.loss!r}) must be one of: {', '.join(LOSSES)}")
        for name in ("online_iterations", "max_iterations"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 0:
                raise ConfigError(f"{name} ({value!r}) must be an integer >= 0")
        for name in ("init_consensus", "gate_release_after"):
            c = getattr(self, name)
            if isinstance(c, bool) or not isinstance(c, int) or c < 1:
                raise ConfigError(f"{name} ({c!r}) must be an integer >= 1")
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
        self._t_nodes = t_nodes
        # heading variance accumulated from node 0: between nodes a < b it is cum[b] - cum[a]
        self._cum_heading_var = np.r_[0.0, np.cumsum(btw.cov[:, 2, 2])]
        if self.gate_probability is not None:
            from scipy.stats import chi2

            self._gate_nis = float(chi2.ppf(self.gate_probability, df=1))

        g = _Graph(
            poses=np.zeros((t_nodes.size, 3)),
            n_first=0,
            n_active=1,
            landmarks=np.zeros((0, 2)),
            landmark_ids=[],
            lm_centre=np.zeros((0, 2)),
            f_pose=np.zeros(0, np.int64),
            f_lm=np.zeros(0, np.int64),
            f_z=np.zeros(0),
        )
        g.poses[0] = start
        online = np.zeros_like(g.poses)
        online[0] = start
        causal = online.copy()
        self.solve_s_: list[float] = []
        chunk_t: list[float] = []
        chunk_k: list[int] = []
        chunk_it: list[int] = []
        self.n_iterations_ = 0
        ends = np.append(np.arange(t0 + self.solve_every_s, t_end, self.solve_every_s), t_end)
        obs_done = 0
        n_recorded = 1  # keyframes whose causal estimate is recorded
        self._lambda = 1e-4
        for t_chunk in ends:
            ts = time.perf_counter()
            n_new = int(np.searchsorted(t_nodes, t_chunk, side="right"))
            self._append_nodes(g, btw, n_new)
            causal[n_recorded:n_new] = g.poses[n_recorded:n_new]  # what the robot knows before the solve
            n_obs = int(np.searchsorted(t_obs, t_chunk, side="right"))
            self._add_bearings(
                g, btw, node_of[obs_done:n_obs], ids[obs_done:n_obs], bearings[obs_done:n_obs], float(t_chunk)
            )
            obs_done = n_obs
            iterations_before = self.n_iterations_
            self._optimise(g, btw, self.online_iterations, converge=True)
            chunk_it.append(self.n_iterations_ - iterations_before)
            online[n_recorded : g.n_active] = g.poses[n_recorded : g.n_active]
            chunk_k.append(g.n_active - n_recorded)
            n_recorded = g.n_active
            if self.window_s is not None:
                self._marginalise_old(g, btw)
            if self.gate_probability is not None:
                self._store_gate_marginals(g, btw)
            self.solve_s_.append(time.perf_counter() - ts)
            chunk_t.append(float(t_chunk))
        tf = time.perf_counter()
        self._optimise(g, btw, self.max_iterations, converge=True)
        self.final_solve_s_ = time.perf_counter() - tf
        tc = time.perf_counter()
        pose_cov, lm_cov = self._marginals(g, btw)
        self.covariance_s_ = time.perf_counter() - tc
        tb = time.perf_counter()
        pose_cov = self._back_substitute(g, pose_cov, lm_cov)
        self.backsubstitution_s_ = time.perf_counter() - tb

        traj, covs = self._at_odometry_times(odometry, t_nodes, btw, g.poses, pose_cov)
        self.online_trajectory_, _ = self._at_odometry_times(odometry, t_nodes, btw, online, None)
        self.causal_trajectory_, _ = self._at_odometry_times(odometry, t_nodes, btw, causal, None)
        self.node_trajectory_ = Trajectory(t_nodes, g.poses)
        self.node_covs_ = pose_cov
        self.graph_ = g
        self.n_nodes_ = int(t_nodes.size)
        self.n_solves_ = len(self.solve_s_)
        self.n_marginalised_ = int(g.n_first)
        self.chunk_t_s_ = np.asarray(chunk_t)
        self.chunk_keyframes_ = np.asarray(chunk_k, dtype=np.int64)
        self.chunk_iterations_ = np.asarray(chunk_it, dtype=np.int64)
        self._fill_stats(stats, g)
        landmarks = self._landmark_estimates(g, lm_cov)
        self.n_pending_ = len(g.pending)
        return SlamResult(
            trajectory=traj,
            pose_covs=covs,
            landmarks=landmarks,
            pending={},
            stats=stats,
            init_mode="smoother",
            wall_time_s=time.perf_counter() - wall0,
            robot_extra=np.zeros((len(traj), 0)),
        )

    # ------------------------------------------------------------------------------ input and output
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

    def _fill_stats(self, stats: SlamStats, g: _Graph) -> None:
        """Bearing counts from every factor ever added, residuals at the final estimate."""
        f_pose, f_lm = (
            np.concatenate(a).astype(np.int64) if a else np.zeros(0, np.int64) for a in (g.all_pose, g.all_lm)
        )
        f_z = np.concatenate(g.all_z) if g.all_z else np.zeros(0)
        err, _, _ = inverse_depth_bearing_error(g.poses[f_pose], g.lm_centre[f_lm], g.landmarks[f_lm], f_z)
        r_final = err / self.bearing_sigma_rad
        outlier = np.abs(r_final) > 3.0
        stats.n_rejected_gate = int(np.count_nonzero(outlier)) + g.n_gated
        stats.n_updates = int(f_z.size - np.count_nonzero(outlier))
        stats.n_registered = len(g.landmark_ids)
        stats.n_rejected_init = int(g.n_dropped + sum(len(b) for b in g.pending.values()))
        stats.update_us = [1e6 * s for s in self.solve_s_]
        stats.nis = list(np.square(r_final[~outlier]))
        self._counts = np.bincount(f_lm, minlength=len(g.landmark_ids))

    def _landmark_estimates(self, g: _Graph, lm_cov: FloatArray) -> dict[int, LandmarkEstimate]:
        """The map as points (``c + u(phi) / rho``, covariance ``J Sigma J^T``), ``registered`` per
        ``register_relative_sigma``; a landmark whose inverse depth is not positive (at infinity or
        behind its centre: bearings that never intersect) is reported 1 km out, unregistered."""
        rho = np.maximum(g.landmarks[:, 1], 1e-3)
        points, J = inverse_depth_points(g.lm_centre, np.column_stack([g.landmarks[:, 0], rho]))
        covs = np.einsum("lij,ljk,lmk->lim", J, lm_cov, J)
        out = {}
        for j, lid in enumerate(g.landmark_ids):
            std = math.sqrt(max(float(np.linalg.eigvalsh(covs[j])[-1]), 0.0))
            registered = bool(g.landmarks[j, 1] > 1e-3) and std <= self.register_relative_sigma / rho[j]
            out[lid] = LandmarkEstimate(
                lid, points[j], covs[j], g.registered_t_s[lid], int(self._counts[j]), "point", registered
            )
        return out

    @staticmethod
    def _at_odometry_times(
        odometry: OdometryLog,
        t_nodes: FloatArray,
        btw: BetweenFactors,
        node_poses: FloatArray,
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
        covs = covs + frac[:, None, None] * _to_world(node_poses[k, 2], btw.cov[seg])
        return traj, covs

    def get_params(self) -> dict[str, Any]:
        """The configuration (the keyword arguments of ``__init__``)."""
        import inspect

        names = inspect.signature(type(self).__init__).parameters
        return {name: getattr(self, name) for name in names if name != "self"}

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
        self, g: _Graph, btw: BetweenFactors, nodes: IntArray, ids: IntArray, z: FloatArray, t_s: float
    ) -> None:
        """Bearings to landmarks of the graph become factors. A new landmark waits for ``init_consensus``
        bearings that agree (:meth:`_agree`); it then enters on the ray of the first of them at depth
        ``1 / rho_init``, in inverse depth about that keyframe's position (module notes), with those
        bearings as its first factors. Older disagreeing bearings are dropped (``n_rejected_init``)."""
        slot = {lid: j for j, lid in enumerate(g.landmark_ids)}
        passed = self._validation_gate(g, btw, nodes, ids, z, slot)
        f_pose, f_lm, f_z = [], [], []
        for k, lid, b, ok in zip(nodes.tolist(), ids.tolist(), z.tolist(), passed.tolist(), strict=True):
            if not ok:
                refused = [(kb, bb) for kb, bb in g.gated.get(lid, []) if kb >= g.n_first] + [(k, b)]
                refused = refused[-self.gate_release_after :]
                if len(refused) < self.gate_release_after or not self._agree(g, refused):
                    g.gated[lid] = refused
                    g.n_gated += 1
                    continue
                g.n_gated -= len(refused) - 1  # released: the map is off, not the identity
                del g.gated[lid]
                for kb, bb in refused:
                    f_pose.append(kb)
                    f_lm.append(slot[lid])
                    f_z.append(bb)
                continue
            g.gated.pop(lid, None)
            if lid in slot:
                f_pose.append(k)
                f_lm.append(slot[lid])
                f_z.append(b)
                continue
            buf = g.pending.setdefault(lid, [])
            buf.append((k, b))
            fresh = [(kb, bb) for kb, bb in buf if kb >= g.n_first]  # not from marginalised keyframes
            g.n_dropped += len(buf) - len(fresh)
            buf[:] = fresh
            if len(buf) > self.init_consensus:
                buf.pop(0)
                g.n_dropped += 1
            if len(buf) < self.init_consensus or not self._agree(g, buf):
                continue
            k0, b0 = buf[0]
            slot[lid] = len(g.landmark_ids)
            g.landmark_ids.append(int(lid))
            g.landmarks = np.vstack([g.landmarks, [[g.poses[k0, 2] + b0, self.rho_init]]])
            g.lm_centre = np.vstack([g.lm_centre, g.poses[k0, :2][None]])
            g.registered_t_s[int(lid)] = t_s
            for kb, bb in buf:
                f_pose.append(kb)
                f_lm.append(slot[lid])
                f_z.append(bb)
            del g.pending[lid]
        fp, fl, fz = np.array(f_pose, np.int64), np.array(f_lm, np.int64), np.array(f_z, float)
        g.f_pose = np.concatenate([g.f_pose, fp])
        g.f_lm = np.concatenate([g.f_lm, fl])
        g.f_z = np.concatenate([g.f_z, fz])
        g.all_pose.append(fp)
        g.all_lm.append(fl)
        g.all_z.append(fz)

    def _store_gate_marginals(self, g: _Graph, btw: BetweenFactors) -> None:
        """The newest keyframe's and the landmarks' marginals after a re-solve, for the next gate."""
        if not g.landmark_ids:
            return
        rows = self._window_rows(g)
        J, _, _ = self._linearise(g.poses[g.n_first : g.n_active], g.landmarks, g, btw, rows)
        assert J is not None
        arrow = _arrow_for_covariance((J.T @ J).tocsr(), 3 * rows.n_pose)
        pose_cov, s_inv = arrow.newest_and_landmark_marginals()
        n_lm = len(g.landmark_ids)
        g.gate_node = g.n_active - 1
        g.gate_pose_cov = pose_cov
        g.gate_lm_cov = np.array([s_inv[2 * j : 2 * j + 2, 2 * j : 2 * j + 2] for j in range(n_lm)])

    def _validation_gate(
        self, g: _Graph, btw: BetweenFactors, nodes: IntArray, ids: IntArray, z: FloatArray, slot: dict
    ) -> NDArray[np.bool_]:
        """Which bearings pass the validation gate (``gate_probability``): every one to a landmark not yet
        in the graph, or before the first marginals; the others by their innovation's NIS."""
        passed = np.ones(nodes.size, dtype=bool)
        if self.gate_probability is None or g.gate_pose_cov is None or g.gate_lm_cov is None:
            return passed
        n_cov = g.gate_lm_cov.shape[0]  # landmarks that entered since have no marginal yet: not gated
        known = np.array([slot.get(lid, n_cov) < n_cov for lid in ids.tolist()], dtype=bool)
        if not np.any(known):
            return passed
        lm = np.array([slot[lid] for lid in ids[known].tolist()], dtype=np.int64)
        k = nodes[known]
        err, j_x, j_l = inverse_depth_bearing_error(g.poses[k], g.lm_centre[lm], g.landmarks[lm], z[known])
        # the pose marginal grown by the odometry between the solved keyframe and each bearing's
        a = g.gate_node
        grown = np.cumsum(_to_world(g.poses[a : g.n_active - 1, 2], btw.cov[a : g.n_active - 1]), axis=0)
        grown = np.concatenate([np.zeros((1, 3, 3)), grown])
        step = np.clip(k - a, 0, grown.shape[0] - 1)
        cov_x = g.gate_pose_cov[None] + grown[step]
        var = (
            self.bearing_sigma_rad**2
            + np.einsum("mi,mij,mj->m", j_x, cov_x, j_x)
            + np.einsum("mi,mij,mj->m", j_l, g.gate_lm_cov[lm], j_l)
        )
        passed[known] = err * err / var <= self._gate_nis
        return passed

    def _agree(self, g: _Graph, buf: list[tuple[int, float]]) -> bool:
        """Whether buffered bearings can come from one point: within ``init_gate_sigmas`` of either the
        least-squares intersection of their rays (in front of every keyframe) or one direction (a point
        far away, or seen from one place), at the current keyframe estimates. The sigma is the bearing's
        and the odometry's heading uncertainty since the first of them, in quadrature. Sporadic wrong
        identities fail this; a landmark seen while turning on the spot passes at once."""
        nodes = np.array([k for k, _ in buf], dtype=np.int64)
        z = np.array([b for _, b in buf])
        poses = g.poses[nodes]
        drift = self._cum_heading_var[nodes] - self._cum_heading_var[nodes[0]]
        sigma = np.sqrt(self.bearing_sigma_rad**2 + np.abs(drift))
        ang = poses[:, 2] + z
        mean = math.atan2(float(np.mean(np.sin(ang))), float(np.mean(np.cos(ang))))
        if np.all(np.abs(wrap_angle(ang - mean)) <= self.init_gate_sigmas * sigma):
            return True
        x, _, _, depths = triangulate_bearings(poses, z)
        if not np.all(np.isfinite(x)) or np.any(depths <= 0):
            return False
        d = x[None] - poses[:, :2]
        r = wrap_angle(np.arctan2(d[:, 1], d[:, 0]) - ang)
        return bool(np.all(np.abs(r) <= self.init_gate_sigmas * sigma))

    # ------------------------------------------------------------------------------ linearisation
    def _window_rows(self, g: _Graph) -> _Rows:
        n = g.n_active - g.n_first
        n_lm = len(g.landmark_ids)
        return _Rows(
            offset=g.n_first,
            n_pose=n,
            lm_col=3 * n + 2 * np.arange(n_lm),
            n_cols=3 * n + 2 * n_lm,
            start=g.n_first == 0,
            between=np.arange(g.n_first, g.n_active - 1),
            bearing=np.arange(g.f_z.size),
            depth=np.arange(n_lm),
        )

    def _linearise(
        self,
        poses: FloatArray,
        lms: FloatArray,
        g: _Graph,
        btw: BetweenFactors,
        rows: _Rows,
        *,
        jacobian: bool = True,
    ) -> tuple[sp.csr_matrix | None, FloatArray, float]:
        """Whitened, robust-weighted residuals ``r`` and sparse Jacobian ``J`` of the factors in ``rows``,
        and the cost (robust loss on the bearings). ``poses`` are the pose variables ``rows.offset...``.
        Row blocks: start prior (3), marginal prior, between (3 each), bearings, depth priors."""
        res, coo, cost = [], [], 0.0
        off = rows.offset

        def block(r: FloatArray, cols: IntArray, vals: FloatArray) -> None:
            res.append(r)
            if jacobian:
                coo.append((cols.reshape(r.size, -1), vals.reshape(r.size, -1)))

        pose_cols = 3 * np.arange(rows.n_pose)[:, None] + np.arange(3)[None]  # (n, 3)
        if rows.start:
            e0 = poses[0] - self._prior
            e0[2] = wrap_angle(e0[2])
            r0 = self._w_prior @ e0
            block(r0, np.tile(pose_cols[0], (3, 1)), self._w_prior)
        if g.prior is not None:
            p = g.prior
            x = np.concatenate([poses[p.node - off], lms[p.lm].ravel()])
            dx = x - p.x_lin
            dx[2] = wrap_angle(dx[2])
            lm_cols = (rows.lm_col[p.lm][:, None] + np.arange(2)).ravel()
            cols = np.concatenate([pose_cols[p.node - off], lm_cols])
            block(p.J @ dx + p.r0, np.tile(cols, (p.J.shape[0], 1)), p.J)
        ks = rows.between
        if ks.size:
            a = ks - off
            e, j_a, j_b = between_error(poses[a], poses[a + 1], btw.z[ks])
            W = btw.sqrt_info[ks]
            cols = np.concatenate([pose_cols[a], pose_cols[a + 1]], axis=1)  # (k, 6)
            block(
                np.einsum("kij,kj->ki", W, e).ravel(),
                np.repeat(cols, 3, axis=0),
                np.concatenate([W @ j_a, W @ j_b], axis=2).reshape(-1, 6),
            )
        if rows.bearing.size:
            node, lm = g.f_pose[rows.bearing] - off, g.f_lm[rows.bearing]
            eb, j_r, j_l = inverse_depth_bearing_error(
                poses[node], g.lm_centre[lm], lms[lm], g.f_z[rows.bearing]
            )
            r_z = eb / self.bearing_sigma_rad
            w, rho = robust_weights(r_z, self.loss, self.loss_scale)
            cost += float(np.sum(rho))
            sw = np.sqrt(w)
            cols = np.concatenate([pose_cols[node], rows.lm_col[lm][:, None] + np.arange(2)], axis=1)
            vals = np.column_stack([j_r, j_l]) * (sw / self.bearing_sigma_rad)[:, None]
            res.append(sw * r_z)
            if jacobian:
                coo.append((cols, vals))
            cost -= 0.5 * float(np.sum(w * r_z * r_z))  # added back with every block below
        if rows.depth.size:
            j = rows.depth
            block(
                (lms[j, 1] - self.rho_init) / self.sigma_rho,
                rows.lm_col[j] + 1,
                np.full(j.size, 1.0 / self.sigma_rho),
            )
        r = np.concatenate(res) if res else np.zeros(0)
        cost += 0.5 * float(r @ r)
        if not jacobian:
            return None, r, cost
        starts = np.cumsum([0] + [c.shape[0] for c, _ in coo])[:-1]
        rows_idx = np.concatenate(
            [s + np.repeat(np.arange(c.shape[0]), c.shape[1]) for s, (c, _) in zip(starts, coo, strict=True)]
        )
        cols_idx = np.concatenate([c.ravel() for c, _ in coo])
        vals = np.concatenate([v.ravel() for _, v in coo])
        J = sp.csr_matrix((vals, (rows_idx, cols_idx)), shape=(r.size, rows.n_cols))
        return J, r, cost

    # ------------------------------------------------------------------------------ inference
    def _optimise(self, g: _Graph, btw: BetweenFactors, iterations: int, *, converge: bool = False) -> None:
        """Levenberg-Marquardt (IRLS for the robust loss) on the window, in place."""
        self._transport_prior(g)
        rows = self._window_rows(g)
        n = rows.n_pose
        poses, lms = g.poses[g.n_first : g.n_active].copy(), g.landmarks.copy()
        lam = self._lambda
        _, _, cost = self._linearise(poses, lms, g, btw, rows, jacobian=False)
        for _ in range(iterations):
            J, r, _ = self._linearise(poses, lms, g, btw, rows)
            assert J is not None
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
                _, _, new_cost = self._linearise(new_poses, new_lms, g, btw, rows, jacobian=False)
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
        g.poses[g.n_first : g.n_active], g.landmarks = poses, lms

    # ------------------------------------------------------------------------------ marginalisation
    def _marginalise_old(self, g: _Graph, btw: BetweenFactors) -> None:
        """Marginalise the keyframes older than ``window_s`` before the newest (module notes)."""
        assert self.window_s is not None
        t = self._t_nodes
        stop = int(np.searchsorted(t, t[g.n_active - 1] - self.window_s, side="left"))
        stop = min(stop, g.n_active - 2)
        if stop <= g.n_first:
            return
        self._transport_prior(g)
        first = g.n_first
        in_block = (g.f_pose >= first) & (g.f_pose < stop)
        bearing = np.flatnonzero(in_block)
        lm_set = set(g.f_lm[bearing].tolist())
        if g.prior is not None:
            lm_set |= set(g.prior.lm.tolist())
        lm = np.array(sorted(lm_set), dtype=np.int64)
        m = stop - first  # marginalised poses; variables: their poses, pose `stop`, the landmarks lm
        n_cols = 3 * (m + 1) + 2 * lm.size
        lm_col = np.full(len(g.landmark_ids), -1, np.int64)
        lm_col[lm] = 3 * (m + 1) + 2 * np.arange(lm.size)
        rows = _Rows(
            offset=first,
            n_pose=m + 1,
            lm_col=lm_col,
            n_cols=n_cols,
            start=first == 0,
            between=np.arange(first, stop),
            bearing=bearing,
            depth=np.zeros(0, np.int64),
        )
        poses = g.poses[first : stop + 1]
        J, r, _ = self._linearise(poses, g.landmarks, g, btw, rows)
        assert J is not None
        Jd = J.toarray()
        H, grad = Jd.T @ Jd, Jd.T @ r
        o = 3 * m
        H_oo, H_os, H_ss = H[:o, :o], H[:o, o:], H[o:, o:]
        chol = cho_factor(H_oo)
        K = -cho_solve(chol, H_os)
        k0 = -cho_solve(chol, grad[:o])
        H_m = H_ss + H_os.T @ K
        g_m = grad[o:] + K.T @ grad[:o]
        H_m = 0.5 * (H_m + H_m.T)
        lam, V = np.linalg.eigh(H_m)
        ok = lam > 1e-12 * max(float(lam[-1]), 1e-300)
        sq = np.sqrt(lam[ok])
        J_p = sq[:, None] * V[:, ok].T
        r_p0 = (V[:, ok].T @ g_m) / sq
        x_s = np.concatenate([g.poses[stop], g.landmarks[lm].ravel()])
        cov_o = cho_solve(chol, np.eye(o))
        idx = np.arange(m)
        cov_diag = cov_o.reshape(m, 3, m, 3)[idx, :, idx, :]
        g.conditionals.append(
            _Conditional(first, stop, lm, g.poses[first:stop].copy(), x_s.copy(), K, k0, cov_diag)
        )
        g.prior = _MarginalPrior(stop, lm, x_s, J_p, r_p0)
        keep = ~in_block
        g.f_pose, g.f_lm, g.f_z = g.f_pose[keep], g.f_lm[keep], g.f_z[keep]
        g.n_first = stop

    @staticmethod
    def _gauge_basis(pose: FloatArray, centres: FloatArray, lms: FloatArray) -> FloatArray:
        """Tangents (3 + 2 L, 3) at ``[pose, landmarks]`` of moving the whole map: along x, along y, and
        a rotation about the origin; landmarks in inverse depth about their fixed centres."""
        n = lms.shape[0]
        N = np.zeros((3 + 2 * n, 3))
        N[0, 0] = N[1, 1] = N[2, 2] = 1.0
        N[0, 2], N[1, 2] = -pose[1], pose[0]
        if n:
            rho = np.where(np.abs(lms[:, 1]) < 1e-3, 1e-3, lms[:, 1])
            pts, Jp = inverse_depth_points(centres, np.column_stack([lms[:, 0], rho]))
            T = np.zeros((n, 2, 3))
            T[:, 0, 0] = T[:, 1, 1] = 1.0
            T[:, 0, 2], T[:, 1, 2] = -pts[:, 1], pts[:, 0]
            N[3:] = np.linalg.solve(Jp, T).reshape(2 * n, 3)
        return N

    def _transport_prior(self, g: _Graph) -> None:
        """Re-expand the marginal prior about the current estimate, keeping its information on moving
        the whole map (module notes, *A prior that cannot observe the map's rotation*).

        The prior ``r(x) = r0 + J (x - x_lin)`` is rewritten about the current ``x`` with
        ``r0' = r(x)`` and ``J' = J + J (N_lin - N) (N^T H N)^-1 N^T H`` (``H = J^T J``; ``N``,
        ``N_lin``: :meth:`_gauge_basis` at ``x`` and at ``x_lin``). Then ``J' N = J N_lin``: along a move
        of the whole map the prior holds exactly what it held where it was formed (the start pose's
        information), and ``J' v = J v`` for every change of shape ``v`` that is ``H``-orthogonal to
        those moves (``N^T H v = 0``), a choice that does not depend on the units of the variables (m,
        rad, 1/m), where the Euclidean pseudo-inverse ``N^+`` would."""
        if not self.gauge_consistent_prior or g.prior is None:
            return
        p = g.prior
        x = np.concatenate([g.poses[p.node], g.landmarks[p.lm].ravel()])
        dx = x - p.x_lin
        dx[2] = wrap_angle(dx[2])
        n_lin = self._gauge_basis(p.x_lin[:3], g.lm_centre[p.lm], p.x_lin[3:].reshape(-1, 2))
        n_cur = self._gauge_basis(x[:3], g.lm_centre[p.lm], x[3:].reshape(-1, 2))
        r0 = p.J @ dx + p.r0
        A = n_cur.T @ (p.J.T @ p.J)  # N^T H
        left_inverse = np.linalg.lstsq(A @ n_cur, A, rcond=None)[0]  # (N^T H N)^-1 N^T H
        J = p.J + p.J @ (n_lin - n_cur) @ left_inverse
        g.prior = _MarginalPrior(p.node, p.lm, x, J, r0)

    # ------------------------------------------------------------------------------ covariances
    def _marginals(self, g: _Graph, btw: BetweenFactors) -> tuple[FloatArray, FloatArray]:
        """Window pose (N, 3, 3; zero before the window) and landmark (L, 2, 2) marginal covariances from
        ``H = J^T J`` (module notes); keeps the joint of the first window pose and the landmarks."""
        rows = self._window_rows(g)
        n, n_lm = rows.n_pose, len(g.landmark_ids)
        J, _, _ = self._linearise(g.poses[g.n_first : g.n_active], g.landmarks, g, btw, rows)
        assert J is not None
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
        joint = np.zeros((3 + 2 * n_lm, 3 + 2 * n_lm))  # [first window pose, landmarks]
        joint[:3, :3] = pose_cov[0]
        if n_lm:
            arrow = _arrow_for_covariance(H, npv)
            lam, V = np.linalg.eigh(arrow.S)
            lam = np.maximum(lam, 1e-12 * max(float(lam[-1]), 1e-300))
            S_inv = (V / lam) @ V.T
            lm_cov = np.array([S_inv[2 * j : 2 * j + 2, 2 * j : 2 * j + 2] for j in range(n_lm)])
            Wp = arrow.A_inv_B.reshape(n, 3, 2 * n_lm)
            pose_cov = pose_cov + np.einsum("nia,ab,njb->nij", Wp, S_inv, Wp)
            joint[:3, :3] = pose_cov[0]
            joint[:3, 3:] = -Wp[0] @ S_inv
            joint[3:, :3] = joint[:3, 3:].T
            joint[3:, 3:] = S_inv
        self._first_joint = joint
        out = np.zeros((g.poses.shape[0], 3, 3))
        out[g.n_first : g.n_active] = pose_cov
        return out, lm_cov

    def _back_substitute(self, g: _Graph, pose_cov: FloatArray, lm_cov: FloatArray) -> FloatArray:
        """Marginalised keyframes from the conditionals, newest first (module notes): means
        ``x_o = x_lin_o + k0 + K (x_s - x_lin_s)`` and marginals ``cov_o + K Sigma_s K^T``."""
        joint = self._first_joint  # over [pose of the next block's first keyframe, all landmarks]
        all_lm = np.arange(len(g.landmark_ids))
        joint_lm = all_lm
        for c in reversed(g.conditionals):
            m = c.stop - c.first
            x_s = np.concatenate([g.poses[c.stop], g.landmarks[c.lm].ravel()])
            dx = x_s - c.x_lin_s
            dx[2] = wrap_angle(dx[2])
            delta = (c.k0 + c.K @ dx).reshape(m, 3)
            new = c.x_lin_o + delta
            new[:, 2] = wrap_angle(new[:, 2])
            g.poses[c.first : c.stop] = new
            pos = np.searchsorted(joint_lm, c.lm)  # c.lm is a subset of joint_lm
            sel = np.concatenate([np.arange(3), 3 + (2 * pos[:, None] + np.arange(2)).ravel()])
            sigma_s = joint[np.ix_(sel, sel)]
            Km = c.K.reshape(m, 3, -1)
            pose_cov[c.first : c.stop] = c.cov_diag + np.einsum("mia,ab,mjb->mij", Km, sigma_s, Km)
            first = Km[0]
            nxt = np.zeros((3 + 2 * c.lm.size, 3 + 2 * c.lm.size))
            nxt[:3, :3] = pose_cov[c.first]
            nxt[:3, 3:] = first @ sigma_s[:, 3:]
            nxt[3:, :3] = nxt[:3, 3:].T
            nxt[3:, 3:] = sigma_s[3:, 3:]
            joint, joint_lm = nxt, c.lm
        return 0.5 * (pose_cov + np.swapaxes(pose_cov, 1, 2))
