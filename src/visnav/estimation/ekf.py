"""An extended Kalman filter over a growing state: a robot block followed by landmark blocks.

State ``x = [x_r (r), l_1 (k_1), l_2 (k_2), ...]`` with covariance ``P`` (n x n), as in Eq. 4 of the
SLAM seed paper. The robot block is the pose ``[x, y, theta]`` (r = 3, the default) optionally followed
by further robot states (odometry calibration, biases): ``r`` is taken from ``robot_mean``'s shape. A
measurement model whose robot Jacobian has fewer than ``r`` columns depends on the first ones only (the
pose); its Jacobian is zero-padded implicitly (the extra columns are never multiplied).

The filter exploits the structure of SLAM:

* **Prediction** changes only the robot: ``P_rr <- F_x P_rr F_x^T + F_u Q F_u^T`` and
  ``P_rl <- F_x P_rl``, O(n) per step (Eq. 5-7).
* **Update** with a model that sees the robot and one landmark has a Jacobian ``H`` whose only
  non-zero columns are the robot's and that landmark's. ``P H^T`` is then a sum of two thin products
  (O(n m)), and ``P <- P - (P H^T) S^-1 (P H^T)^T`` (Eq. 11-14) is a symmetric rank-m update done
  in place by BLAS ``dsyr`` / ``dsyrk``: O(n^2) with no n x n temporary.

Storage: ``P`` is kept in a Fortran-ordered array. Above :data:`DENSE_MAX_N` states only its lower
triangle is kept up to date (the layout BLAS's symmetric routines update in place) and the strict
upper triangle is filled when :attr:`EKF.P` is read. There, updates are also *deferred*: the filter
holds ``P = L - U U^T`` with ``U`` (n x c, c <= :data:`DEFERRED_RANK`) the stacked ``W = P H^T L_S^-T``
of the last updates, and folds ``U`` into ``L`` with one rank-c ``dsyrk`` (one pass over P for c
updates instead of c passes) when ``U`` is full or the whole ``P`` is read. Until then the columns,
blocks and gains an update needs are corrected by ``U`` (O(n c)), and a prediction maps the robot rows
of ``U`` through ``F_x`` (``T P T^T = T L T^T - (T U)(T U)^T``): every result is exact, the same
arithmetic regrouped. Up to :data:`DENSE_MAX_N` states (the paper's
12-landmark map has 27) both triangles are kept, exactly symmetric, and an update is a handful of
NumPy/BLAS calls on the full matrix: there, call overhead costs more than the arithmetic.
"""

from __future__ import annotations

import math
from functools import lru_cache
from typing import NamedTuple

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.linalg import blas
from scipy.stats import chi2

from visnav.errors import ConfigError
from visnav.estimation.models import MeasurementModel, MotionModel

FloatArray = NDArray[np.float64]
ROBOT_DIM = 3
_MIRROR_BLOCK = 256
#: Largest state dimension kept as a full symmetric matrix (see the module docstring). Chosen with
#: ``benchmarks/ekf_update.py``: the full-matrix path was faster up to n = 303 (150 landmarks) and the
#: lower-triangle path from about n = 400 on (2-core dev machine, loaded; the crossover was noisy).
DENSE_MAX_N = 256
#: Most updates held as ``U`` before one ``dsyrk`` folds them into the lower triangle (large states).
#: Chosen at n = 2003 (1000 landmarks, streams of 128 bearing updates, 2-core dev machine): per update
#: 0.38 ms at rank 4, 0.28 at 8, 0.21 at 16, 0.19 at 32 and at 64; memory for ``U`` grows with it.
DEFERRED_RANK = 32
_TWO_PI = 2.0 * math.pi


class UpdateResult(NamedTuple):
    """What one measurement update did (immutable; falsy when the gate rejected the measurement).

    Attributes
    ----------
    accepted : False when the Mahalanobis gate rejected the measurement (the state is unchanged).
    nis : normalised innovation squared ``nu^T S^-1 nu``.
    innovation : ``nu = z - h(x)``, shape (m,).
    innovation_cov : ``S = H P H^T + R``, shape (m, m).
    gate_threshold : chi-square threshold used, ``inf`` when no gate was asked for.
    """

    accepted: bool
    nis: float
    innovation: FloatArray
    innovation_cov: FloatArray
    gate_threshold: float

    def __bool__(self) -> bool:
        return self.accepted


@lru_cache(maxsize=64)
def chi2_gate(probability: float, dof: int) -> float:
    """The NIS threshold that a correct measurement stays under with ``probability``."""
    if not 0.0 < probability < 1.0:
        raise ConfigError(f"gate probability ({probability}) must be in (0, 1)")
    return float(chi2.ppf(probability, dof))


class EKF:
    """EKF-SLAM state with O(n) prediction and O(n^2) in-place updates.

    Parameters
    ----------
    robot_mean : array of shape (r,), r >= 3: initial ``[x_m, y_m, theta_rad, ...]`` in the world frame
        (``theta`` at index 2 is kept wrapped; further entries are free robot states).
    robot_cov : array of shape (r, r), its covariance.
    joseph : bool, default=False
        Use the expansion of the Joseph form, ``P - K (PH^T)^T - (PH^T) K^T + K S K^T``, as an
        in-place symmetric rank-2m update. In exact arithmetic it equals
        ``(I - K H) P (I - K H)^T + K R K^T`` for any gain and the standard form for the optimal
        one. Unlike that product, the expansion is *not* positive semi-definite by construction: it
        subtracts as much as the standard form, so it buys no protection against round-off here and
        is offered for comparison with textbooks. The dense factored product (O(n^3)) is
        :func:`visnav.estimation.reference.dense_joseph_update`.
    deferred_rank : int, default=:data:`DEFERRED_RANK`
        Above :data:`DENSE_MAX_N` states, how many rank-one terms of the covariance update are held
        before one ``dsyrk`` folds them into ``P`` (see the module docstring); 1 folds each update at
        once.

    Examples
    --------
    >>> from visnav.estimation import EKF, BearingModel
    >>> ekf = EKF([0.0, 0.0, 0.0], np.diag([0.01, 0.01, 0.001]))
    >>> ekf.add_landmark(7, mean=[2.0, 1.0], cov=np.eye(2))
    >>> result = ekf.update([0.45], BearingModel(sigma_rad=0.02), landmark_id=7)
    >>> bool(result)
    True
    """

    def __init__(
        self,
        robot_mean: ArrayLike,
        robot_cov: ArrayLike,
        *,
        joseph: bool = False,
        deferred_rank: int = DEFERRED_RANK,
    ) -> None:
        mean = np.asarray(robot_mean, dtype=float).reshape(-1)
        cov = np.asarray(robot_cov, dtype=float)
        r = mean.shape[0]
        if r < ROBOT_DIM or cov.shape != (r, r):
            raise ConfigError(
                f"robot_mean must have shape (r,) with r >= 3 and robot_cov (r, r), got {mean.shape}, "
                f"{cov.shape}"
            )
        _check_finite("robot_mean", mean)
        _check_finite("robot_cov", cov)
        if int(deferred_rank) < 1:
            raise ConfigError(f"deferred_rank ({deferred_rank}) must be >= 1")
        self.joseph = joseph
        self.deferred_rank = int(deferred_rank)
        self._r = r
        self._x = mean.copy()
        self._L = np.asfortranarray(0.5 * (cov + cov.T))  # lower triangle is authoritative
        self._upper_valid = True
        self._index: dict[int, tuple[int, int]] = {}  # landmark id -> (first row, dimension)
        self._noise_cache: tuple[MeasurementModel, float] | None = None
        self._columns_of: dict[tuple[int, int, int], NDArray[np.intp]] = {}
        self._U = np.zeros((r, 0), order="F")  # deferred updates: P = L - U[:, :c] U[:, :c]^T
        self._pending = 0  # c

    # ----------------------------------------------------------------- state access
    @property
    def n(self) -> int:
        """Dimension of the full state."""
        return int(self._x.shape[0])

    @property
    def robot_dim(self) -> int:
        """Size ``r`` of the robot block (3 for a bare pose)."""
        return self._r

    @property
    def x(self) -> FloatArray:
        """The state mean, shape (n,) (a read-only view)."""
        v = self._x.view()
        v.flags.writeable = False
        return v

    @property
    def P(self) -> FloatArray:
        """The full symmetric covariance, shape (n, n) (a read-only view)."""
        self._flush()
        self._mirror()
        v = self._L.view()
        v.flags.writeable = False
        return v

    @property
    def robot_mean(self) -> FloatArray:
        """The robot block of the mean, shape (r,)."""
        return self._x[: self._r].copy()

    @property
    def robot_cov(self) -> FloatArray:
        """The robot block of ``P``, shape (r, r)."""
        return self._block(0, self._r)

    @property
    def landmark_ids(self) -> list[int]:
        return list(self._index)

    def has_landmark(self, landmark_id: int) -> bool:
        return landmark_id in self._index

    def landmark_slot(self, landmark_id: int) -> tuple[int, int]:
        """``(first state row, dimension)`` of ``landmark_id``'s block; ``KeyError`` if absent."""
        return self._slot(landmark_id)

    def landmark_mean(self, landmark_id: int) -> FloatArray:
        start, k = self._slot(landmark_id)
        return self._x[start : start + k].copy()

    def landmark_cov(self, landmark_id: int) -> FloatArray:
        start, k = self._slot(landmark_id)
        return self._block(start, k)

    def marginal_cov(self, indices: ArrayLike) -> FloatArray:
        """``P[np.ix_(indices, indices)]`` for a few state indices, without forming or folding ``P``
        (O(k^2 + k c) for k indices and c deferred updates)."""
        idx = np.asarray(indices, dtype=np.intp).reshape(-1)
        if idx.size and (idx.min() < 0 or idx.max() >= self.n):
            raise IndexError(f"state indices must be in [0, {self.n}), got {idx.min()}..{idx.max()}")
        sub = self._L[np.maximum.outer(idx, idx), np.minimum.outer(idx, idx)]
        if self._pending:
            U_i = self._U[idx, : self._pending]
            sub -= U_i @ U_i.T
        return sub

    def robot_cross_cov(self) -> FloatArray:
        """``P[0:r, :]``, shape (r, n): what a landmark initialiser needs for cross-covariances."""
        return self._columns(0, self._r).T

    # ----------------------------------------------------------------- structure changes
    def add_landmark(
        self, landmark_id: int, mean: ArrayLike, cov: ArrayLike, cross_cov: ArrayLike | None = None
    ) -> None:
        """Append a landmark block.

        Parameters
        ----------
        mean : array of shape (k,)
        cov : array of shape (k, k), its marginal covariance.
        cross_cov : array of shape (k, n), covariance with the existing state; ``None`` means zero,
            as Eq. 19 of the seed paper does (which makes the filter over-confident).
        """
        if landmark_id in self._index:
            raise ConfigError(f"landmark {landmark_id} is already in the state")
        m = np.asarray(mean, dtype=float).reshape(-1)
        k = m.shape[0]
        c = np.asarray(cov, dtype=float)
        if c.shape != (k, k):
            raise ConfigError(f"landmark cov must have shape ({k}, {k}), got {c.shape}")
        _check_finite("landmark mean", m)
        _check_finite("landmark cov", c)
        self._flush()
        n = self.n
        new = np.zeros((n + k, n + k), order="F")
        new[:n, :n] = self._L
        new[n:, n:] = 0.5 * (c + c.T)
        if cross_cov is not None:
            x_cov = np.asarray(cross_cov, dtype=float)
            if x_cov.shape != (k, n):
                raise ConfigError(f"cross_cov must have shape ({k}, {n}), got {x_cov.shape}")
            _check_finite("cross_cov", x_cov)
            new[n:, :n] = x_cov
            new[:n, n:] = x_cov.T
        self._L = new
        self._x = np.concatenate([self._x, m])
        self._index[landmark_id] = (n, k)

    def remove_landmark(self, landmark_id: int) -> None:
        """Delete a landmark block (marginalising it out of the Gaussian)."""
        start, k = self._slot(landmark_id)
        self._flush()
        keep = np.r_[0:start, start + k : self.n]
        self._L = np.asfortranarray(self._L[np.ix_(keep, keep)])
        self._x = self._x[keep]
        del self._index[landmark_id]
        self._index = {lid: (s - k if s > start else s, d) for lid, (s, d) in self._index.items()}
        self._columns_of.clear()


    # ----------------------------------------------------------------- filtering
    def predict(self, motion: MotionModel, u: ArrayLike, dt_s: float) -> None:
        """Propagate the robot block through ``motion`` with control ``u`` over ``dt_s`` seconds.

        ``motion.jacobians`` must give ``F_x`` of shape (r, r) and ``F_u`` of shape (r, q) with ``Q``
        (q, q) from ``motion.control_cov``.
        """
        u_arr = np.asarray(u, dtype=float).reshape(-1)
        _check_finite("control u", u_arr)
        if not (dt_s >= 0) or not np.isfinite(dt_s):
            raise ValueError(f"dt_s ({dt_s}) must be a finite number >= 0")
        r = self._r
        robot = self._x[:r]
        F_x, F_u = motion.jacobians(robot, u_arr, dt_s)
        Q = motion.control_cov(u_arr, dt_s)
        if F_x.shape != (r, r) or F_u.shape[0] != r:
            raise ValueError(
                f"motion model Jacobians have shapes {F_x.shape}, {F_u.shape}; the robot block has {r} rows"
            )
        self._x[:r] = motion.predict(robot, u_arr, dt_s)
        if self._pending:  # T (L - U U^T) T^T = T L T^T - (T U)(T U)^T, T = diag(F_x, I)
            U_r = self._U[:r, : self._pending]
            U_r[...] = F_x @ U_r
        P_rr = self._block(0, r, deferred=False)
        P_rr_new = F_x @ P_rr @ F_x.T + F_u @ Q @ F_u.T
        L = self._L
        L[:r, :r] = 0.5 * (P_rr_new + P_rr_new.T)
        if self.n > r:
            L[r:, :r] = L[r:, :r] @ F_x.T  # P_lr <- P_lr F_x^T
        if self._upper_valid and self.n <= DENSE_MAX_N:
            L[:r, r:] = L[r:, :r].T  # keep the full matrix exactly symmetric
        else:
            self._upper_valid = False

    def update(
        self,
        z: ArrayLike,
        model: MeasurementModel,
        landmark_id: int | None = None,
        *,
        gate_probability: float | None = None,
    ) -> UpdateResult:
        """Fuse one measurement ``z`` of ``model`` about the robot and (optionally) one landmark.

        Parameters
        ----------
        z : array of shape (m,)
        model : a :class:`~visnav.estimation.models.MeasurementModel`
        landmark_id : the observed landmark, or ``None`` for a robot-only model.
        gate_probability : if given, reject the measurement when its NIS exceeds the chi-square
            quantile of this probability with m degrees of freedom (Mahalanobis gating).
        """
        z_arr = np.asarray(z, dtype=float).reshape(-1)
        dim = model.dim
        if z_arr.shape != (dim,):
            raise ValueError(f"measurement has shape {z_arr.shape}, model expects ({dim},)")
        if dim == 1:
            if not math.isfinite(z_arr[0]):
                raise ValueError("measurement z contains NaN or infinite values")
        else:
            _check_finite("measurement z", z_arr)
        robot = self._x[: self._r]
        if model.landmark_dim:
            if landmark_id is None:
                raise ValueError("this model observes a landmark: pass landmark_id")
            start, k = self._slot(landmark_id)
            if k != model.landmark_dim:
                raise ValueError(
                    f"landmark {landmark_id} has dimension {k}, model expects {model.landmark_dim}"
                )
            landmark = self._x[start : start + k]
        else:
            start, k, landmark = 0, 0, None
        linearize = getattr(model, "linearize", None)
        if linearize is not None:
            z_pred, H = linearize(robot, landmark)
            r = H.shape[1] - k  # columns r..robot_dim of H are zero: the model sees the pose only
        else:
            z_pred = model.predict(robot, landmark)
            H_r, H_l = model.jacobians(robot, landmark)
            r = H_r.shape[1]
            H = np.concatenate((H_r, H_l), axis=1) if k else H_r
        if r > self._r:
            raise ValueError(f"robot Jacobian has {r} columns; the robot block has {self._r}")
        nu = model.residual(z_arr, z_pred)
        if dim == 1 and self._x.shape[0] <= DENSE_MAX_N:
            return self._update_scalar_dense(nu, H, r, start, k, model, gate_probability)
        H_r, H_l = H[:, :r], H[:, r:]

        PHt = self._columns(0, r) @ H_r.T  # (n, m) = P H^T, H sparse
        if k:
            PHt += self._columns(start, start + k) @ H_l.T
        S = H_r @ PHt[:r]
        if k:
            S += H_l @ PHt[start : start + k]
        S = 0.5 * (S + S.T) + model.noise_cov()
        if model.dim == 1:  # scalar fast path: no factorisations
            s = float(S[0, 0])
            if not s > 0:
                raise np.linalg.LinAlgError(f"innovation variance {s} is not positive")
            L_inv = np.array([[1.0 / np.sqrt(s)]])
        else:
            L_inv = np.linalg.inv(np.linalg.cholesky(S))  # S = L L^T; m is tiny
        white = L_inv @ nu
        nis = float(white @ white)
        threshold = chi2_gate(gate_probability, model.dim) if gate_probability is not None else np.inf
        if nis > threshold:
            return UpdateResult(False, nis, nu, S, threshold)

        W = PHt @ L_inv.T  # (n, m): P H^T L^-T, so that K = W L^-1 and K S K^T = W W^T
        K = W @ L_inv
        self._x += K @ nu
        theta = math.remainder(self._x[2], 2.0 * math.pi)
        self._x[2] = theta - 2.0 * math.pi if theta >= math.pi else theta
        if not self.joseph and self._upper_valid and not self._pending and self.n <= DENSE_MAX_N:
            for j in range(W.shape[1]):  # both triangles, exactly symmetric (see _update_scalar_dense)
                _in_place(blas.dger(-1.0, W[:, j], W[:, j], a=self._L, overwrite_a=1), self._L)
            return UpdateResult(True, nis, nu, S, threshold)
        self._upper_valid = False
        if self.joseph:
            self._flush()
            self._L = _syr2k(-1.0, K, PHt, self._L)
            self._L = _syrk(1.0, W, self._L)
        else:
            self._defer(W)
        return UpdateResult(True, nis, nu, S, threshold)

    def _update_scalar_dense(
        self,
        nu: FloatArray,
        H: FloatArray,
        r: int,
        start: int,
        k: int,
        model: MeasurementModel,
        gate_probability: float | None,
    ) -> UpdateResult:
        """Eq. 11-14 for one scalar measurement on the full symmetric ``P`` (small states).

        ``H`` (1, r + k) holds the non-zero entries of H (robot columns ``0..r-1``, then the landmark's). With
        n <= :data:`DENSE_MAX_N`, the product ``P H^T`` with the full (mostly zero) row is one BLAS
        call that costs less than gathering the few columns would. ``P <- P - w w^T`` with
        ``w = P H^T / sqrt(s)`` updates both triangles in place, so P stays exactly symmetric (the
        Joseph expansion equals this for the optimal gain of a scalar measurement).
        """
        if not self._upper_valid or self._pending:
            self._flush()
            self._mirror()
        P = self._L
        key = (r, start, k)
        cols = self._columns_of.get(key)
        if cols is None:  # state indices of H's non-zero entries, kept per landmark slot
            cols = self._columns_of[key] = np.r_[0:r, start : start + k]
        H_row = np.zeros(P.shape[0])
        H_row[cols] = H[0]
        PHt = P.dot(H_row)  # (n,)
        cached = self._noise_cache
        noise = cached[1] if cached is not None and cached[0] is model else self._scalar_noise_variance(model)
        s = noise + PHt.dot(H_row)
        if not s > 0:
            raise np.linalg.LinAlgError(f"innovation variance {s} is not positive")
        innovation = float(nu[0])
        nis = innovation * innovation / s
        threshold = chi2_gate(gate_probability, 1) if gate_probability is not None else np.inf
        if nis > threshold:
            return UpdateResult(False, nis, nu, np.array([[s]]), threshold)
        x = self._x
        _in_place(blas.daxpy(PHt, x, a=innovation / s), x)  # x <- x + K nu, K = P H^T / s
        theta = math.remainder(x[2], _TWO_PI)
        x[2] = theta - _TWO_PI if theta >= math.pi else theta
        blas.dscal(1.0 / math.sqrt(s), PHt)  # in place: w = P H^T / sqrt(s), so that K S K^T = w w^T
        # alpha = -1 is exact, so entries (i, j) and (j, i) round the same product: P stays symmetric
        _in_place(blas.dger(-1.0, PHt, PHt, a=P, overwrite_a=1), P)
        return UpdateResult(True, nis, nu, np.array([[s]]), threshold)

    def _scalar_noise_variance(self, model: MeasurementModel) -> float:
        """``R`` of a scalar model, cached per model object (models are frozen dataclasses)."""
        cached = self._noise_cache
        if cached is not None and cached[0] is model:
            return cached[1]
        variance = float(np.asarray(model.noise_cov(), dtype=float).reshape(-1)[0])
        self._noise_cache = (model, variance)
        return variance

    # ----------------------------------------------------------------- internals
    def _slot(self, landmark_id: int) -> tuple[int, int]:
        try:
            return self._index[landmark_id]
        except KeyError:
            raise KeyError(f"landmark {landmark_id} is not in the state") from None

    def _block(self, start: int, k: int, *, deferred: bool = True) -> FloatArray:
        """Symmetric copy of the diagonal block ``P[start:start+k, start:start+k]`` (of ``L`` alone,
        without the deferred updates, when ``deferred`` is False)."""
        b = self._L[start : start + k, start : start + k].copy()
        _fill_upper(b)
        if deferred and self._pending:
            U_b = self._U[start : start + k, : self._pending]
            b -= U_b @ U_b.T
        return b

    def _columns(self, c0: int, c1: int) -> FloatArray:
        """``P[:, c0:c1]`` (n x w) assembled from the lower triangle and the deferred updates: O(n w)."""
        out = np.empty((self.n, c1 - c0))
        out[c0:] = self._L[c0:, c0:c1]
        out[:c0] = self._L[c0:c1, :c0].T
        _fill_upper(out[c0:c1])
        if self._pending:
            U = self._U[:, : self._pending]
            out -= U @ U[c0:c1].T
        return out

    def _defer(self, W: FloatArray) -> None:
        """Hold ``P <- P - W W^T`` in ``U``; fold ``U`` into ``L`` first when ``W`` does not fit."""
        m, rank = W.shape[1], self.deferred_rank
        if self._U.shape != (self.n, rank) or m > rank:
            self._flush()
            if m > rank:
                self._L = _syrk(-1.0, W, self._L)
                return
            self._U = np.zeros((self.n, rank), order="F")
        if self._pending + m > rank:
            self._flush()
        c = self._pending
        self._U[:, c : c + m] = W
        self._pending = c + m

    def _flush(self) -> None:
        """Fold the deferred updates into the lower triangle: ``L <- L - U U^T``, one BLAS ``dsyrk``."""
        c = self._pending
        if not c:
            return
        U = self._U[:, :c]
        self._L = _syr(-1.0, U[:, 0], self._L) if c == 1 else _syrk(-1.0, U, self._L)
        self._pending = 0
        self._upper_valid = False

    def _mirror(self) -> None:
        """Copy the lower triangle into the upper one, in blocks (no n x n temporary)."""
        if self._upper_valid:
            return
        L, n = self._L, self.n
        for j0 in range(0, n, _MIRROR_BLOCK):
            j1 = min(j0 + _MIRROR_BLOCK, n)
            L[j0:j1, j0:j1] = self._block(j0, j1 - j0, deferred=False)
            L[j0:j1, j1:] = L[j1:, j0:j1].T
        self._upper_valid = True


def _fill_upper(block: FloatArray) -> None:
    """Copy the strict lower triangle of a small square block onto its upper triangle, in place."""
    k = block.shape[0]
    if k <= 8:
        for i in range(1, k):
            block[:i, i] = block[i, :i]
    else:
        iu = np.triu_indices(k, 1)
        block[iu] = block.T[iu]


def _check_finite(name: str, a: FloatArray) -> None:
    if not np.all(np.isfinite(a)):
        raise ValueError(f"{name} contains NaN or infinite values")


def _in_place(result: FloatArray, target: FloatArray) -> FloatArray:
    # f2py copies silently when the layout is wrong; the filter relies on in-place updates.
    if result is not target and not np.shares_memory(result, target):
        raise RuntimeError("BLAS update was not done in place (expected a Fortran-ordered float64 array)")
    return target


def _syr(alpha: float, x: FloatArray, L: FloatArray) -> FloatArray:
    return _in_place(blas.dsyr(alpha, x, lower=1, a=L, overwrite_a=1), L)


def _syrk(alpha: float, A: FloatArray, L: FloatArray) -> FloatArray:
    return _in_place(blas.dsyrk(alpha, A, beta=1.0, c=L, lower=1, overwrite_c=1), L)


def _syr2k(alpha: float, A: FloatArray, B: FloatArray, L: FloatArray) -> FloatArray:
    return _in_place(blas.dsyr2k(alpha, A, B, beta=1.0, c=L, lower=1, overwrite_c=1), L)
