"""Trajectory error metrics: time association, ATE and RPE, with evo's definitions for planar data.

Definitions follow evo (Grupp, https://github.com/MichaelGrupp/evo; ``evo/core/sync.py``,
``evo/core/metrics.py``, ``evo/core/filters.py``) and the TUM RGB-D benchmark (Sturm et al.,
IROS 2012), re-implemented for SE(2) and vectorised; the test-suite checks them against evo.

* **Association** (:func:`associate`): each pose of the trajectory with fewer poses is matched to
  the pose of the other with the nearest time stamp, if within ``max_diff_s``.
* **ATE** (:func:`ate`): the translation part of evo's APE, ``e_i = |p_est,i - p_ref,i|`` after
  (optionally) mapping the estimate by the least-squares rigid transform ``T_ref_est``
  (Umeyama 1991 / Kabsch, no scale).
* **RPE** (:func:`rpe`): for index pairs ``(i, j)``, ``E = (Q_i^-1 Q_j)^-1 (P_i^-1 P_j)`` with ``Q``
  the reference and ``P`` the estimate; the error is ``|t(E)|`` (metres) and ``|theta(E)|``
  (degrees).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray

from visnav.errors import ConfigError
from visnav.geometry import compose, relative
from visnav.trajectory import Trajectory

__all__ = [
    "ErrorStats",
    "AteResult",
    "RpeResult",
    "matching_time_indices",
    "associate",
    "align_se2",
    "ate",
    "rpe",
    "rpe_pairs",
]

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]


# ----------------------------------------------------------------------------- statistics
@dataclass(frozen=True)
class ErrorStats:
    """Summary statistics of an error array, as evo's ``PE.get_all_statistics`` computes them.

    ``rmse = sqrt(mean(e^2))``, ``sse = sum(e^2)``, ``std`` is the population standard deviation
    (``ddof=0``). Units are those of the errors.
    """

    rmse: float
    mean: float
    median: float
    std: float
    min: float
    max: float
    sse: float
    n: int

    @classmethod
    def from_errors(cls, errors: ArrayLike) -> ErrorStats:
        e = np.asarray(errors, dtype=float).reshape(-1)
        if e.size == 0:
            raise ValueError("cannot summarise an empty error array")
        sq = e * e
        return cls(
            rmse=float(np.sqrt(np.mean(sq))),
            mean=float(np.mean(e)),
            median=float(np.median(e)),
            std=float(np.std(e)),
            min=float(np.min(e)),
            max=float(np.max(e)),
            sse=float(np.sum(sq)),
            n=int(e.size),
        )

    def as_dict(self) -> dict[str, float | int]:
        return {"rmse": self.rmse, "mean": self.mean, "median": self.median, "std": self.std,
                "min": self.min, "max": self.max, "sse": self.sse, "n": self.n}


@dataclass(frozen=True)
class _TranslationStats:
    """Statistics of per-pose (ATE) or per-pair (RPE) translation errors, metres."""

    rmse_m: float
    mean_m: float
    median_m: float
    std_m: float
    min_m: float
    max_m: float
    sse: float
    n: int

    @staticmethod
    def _fields_from(stats: ErrorStats) -> dict[str, Any]:
        return {"rmse_m": stats.rmse, "mean_m": stats.mean, "median_m": stats.median, "std_m": stats.std,
                "min_m": stats.min, "max_m": stats.max, "sse": stats.sse, "n": stats.n}

    def _stats_dict(self) -> dict[str, float | int]:
        return {"rmse_m": self.rmse_m, "mean_m": self.mean_m, "median_m": self.median_m,
                "std_m": self.std_m, "min_m": self.min_m, "max_m": self.max_m, "sse": self.sse,
                "n": self.n}


@dataclass(frozen=True)
class AteResult(_TranslationStats):
    """Absolute trajectory error (translation part of APE), metres.

    Attributes
    ----------
    rmse_m, mean_m, median_m, std_m, min_m, max_m : float, statistics of ``errors_m``.
    sse : float, sum of squared errors, m^2.
    n : int, number of compared poses.
    T_ref_est : ndarray of shape (3,), ``[x_m, y_m, theta_rad]`` that maps the estimate into the
        reference frame (identity when ``aligned`` is False).
    errors_m : ndarray of shape (n,), per-pose position error after alignment.
    t_s : ndarray of shape (n,), the reference time stamps of the compared poses.
    aligned : bool, whether ``T_ref_est`` was estimated.
    """

    T_ref_est: FloatArray = field(repr=False)
    errors_m: FloatArray = field(repr=False)
    t_s: FloatArray = field(repr=False)
    aligned: bool = True

    def as_dict(self) -> dict[str, float | int | bool | list[float]]:
        """The scalar statistics and the alignment, JSON-ready."""
        return {**self._stats_dict(), "aligned": self.aligned, "T_ref_est": self.T_ref_est.tolist()}


@dataclass(frozen=True)
class RpeResult(_TranslationStats):
    """Relative pose error over index pairs ``(i, j)``: translation in metres, rotation in degrees.

    Attributes
    ----------
    rmse_m, mean_m, median_m, std_m, min_m, max_m : float, statistics of ``errors_m``.
    sse : float, sum of squared translation errors, m^2.
    n : int, number of pairs.
    errors_m : ndarray of shape (n,), ``|t(E_ij)|``.
    rot_errors_deg : ndarray of shape (n,), ``|theta(E_ij)|`` in [0, 180].
    rotation_deg : ErrorStats of ``rot_errors_deg``.
    pairs : ndarray of shape (n, 2), int, the index pairs ``(i, j)`` into the associated poses.
    t_s : ndarray of shape (n,), reference time stamp of the pair's end ``j`` (evo's ``delta_ids``).
    delta, delta_unit, all_pairs : the pair selection used.
    """

    errors_m: FloatArray = field(repr=False)
    rot_errors_deg: FloatArray = field(repr=False)
    rotation_deg: ErrorStats = field(repr=False)
    pairs: IntArray = field(repr=False)
    t_s: FloatArray = field(repr=False)
    delta: float = 1
    delta_unit: str = "frames"
    all_pairs: bool = False

    def as_dict(self) -> dict[str, object]:
        """The scalar statistics (translation and rotation) and the pair selection, JSON-ready."""
        return {**self._stats_dict(), "rotation_deg": self.rotation_deg.as_dict(), "delta": self.delta,
                "delta_unit": self.delta_unit, "all_pairs": self.all_pairs}


# ----------------------------------------------------------------------------- association
def matching_time_indices(
    t1_s: ArrayLike, t2_s: ArrayLike, max_diff_s: float = 0.01, offset2_s: float = 0.0
) -> tuple[IntArray, IntArray]:
    """Indices ``(i1, i2)`` matching each stamp of ``t1_s`` to its nearest in ``t2_s + offset2_s``.

    Same rule as evo's ``sync.matching_time_indices`` for sorted ``t2_s``: a stamp of ``t1_s`` is
    kept when its nearest neighbour is within ``max_diff_s``; on a tie the earlier stamp wins.
    ``i2`` may repeat when ``t1_s`` is locally denser than ``t2_s``.

    Parameters
    ----------
    t1_s : array of shape (N1,), seconds.
    t2_s : array of shape (N2,), seconds, non-decreasing.
    """
    t1 = np.asarray(t1_s, dtype=float).reshape(-1)
    t2 = np.asarray(t2_s, dtype=float).reshape(-1) + offset2_s
    if t2.size == 0 or t1.size == 0:
        return np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.int64)
    if np.any(np.diff(t2) < 0):
        raise ValueError("t2_s must be sorted (non-decreasing)")
    in_range = (t1 >= t2[0] - max_diff_s) & (t1 <= t2[-1] + max_diff_s)
    upper = np.minimum(np.searchsorted(t2, t1, side="right"), t2.size - 1)
    diff_ub = t2[upper] - t1
    diff_lb = np.where(upper > 0, t1 - t2[np.maximum(upper - 1, 0)], np.inf)
    take_ub = (diff_ub <= max_diff_s) & (diff_ub < diff_lb)
    take_lb = ~take_ub & (diff_lb <= max_diff_s) & (diff_lb <= diff_ub)
    keep = in_range & (take_ub | take_lb)
    i2 = np.where(take_ub, upper, upper - 1)
    return np.flatnonzero(keep).astype(np.int64), i2[keep].astype(np.int64)


def associate(
    traj_ref: Trajectory, traj_est: Trajectory, max_diff_s: float = 0.01, offset_s: float = 0.0
) -> tuple[Trajectory, Trajectory]:
    """Reduce both trajectories to the poses matched by nearest time stamp (evo's
    ``sync.associate_trajectories`` with ``SyncMethod.nearest_time``).

    The trajectory with fewer poses (``traj_est`` when equal) is matched into the other, so none
    of its poses within reach is lost. Each keeps its own time stamps.

    Parameters
    ----------
    traj_ref, traj_est : the trajectories.
    max_diff_s : float, default=0.01
        Largest accepted time difference, seconds.
    offset_s : float, default=0.0
        Added to the estimate's time stamps for the matching only.

    Returns
    -------
    (traj_ref, traj_est) reduced to the same number of poses, in time order.

    Raises
    ------
    ConfigError
        No pose matches, or two poses of the sparser trajectory match the same pose of the denser
        one (evo would duplicate it; a ``Trajectory`` cannot hold a repeated time stamp): lower
        ``max_diff_s``.
    """
    est_longer = len(traj_est) > len(traj_ref)
    short, long_ = (traj_ref, traj_est) if est_longer else (traj_est, traj_ref)
    offset_long_s = offset_s if est_longer else -offset_s
    i_short, i_long = matching_time_indices(short.t_s, long_.t_s, max_diff_s, offset_long_s)
    if i_short.size == 0:
        raise ConfigError(
            f"max_diff_s ({max_diff_s!r}) with offset_s ({offset_s!r}) matches no time stamps between "
            f"the reference [{traj_ref.t_s[0]}, {traj_ref.t_s[-1]}] s and the estimate "
            f"[{traj_est.t_s[0]}, {traj_est.t_s[-1]}] s"
        )
    repeated = np.flatnonzero(np.diff(i_long) == 0)
    if repeated.size:
        k = repeated[0]
        raise ConfigError(
            f"max_diff_s ({max_diff_s!r}) matches the poses at t={short.t_s[i_short[k]]} s and "
            f"t={short.t_s[i_short[k + 1]]} s to the same pose at t={long_.t_s[i_long[k]]} s; lower it"
        )
    a = Trajectory(short.t_s[i_short], short.poses[i_short])
    b = Trajectory(long_.t_s[i_long], long_.poses[i_long])
    return (a, b) if est_longer else (b, a)


# ----------------------------------------------------------------------------- ATE
def align_se2(xy_est: ArrayLike, xy_ref: ArrayLike) -> FloatArray:
    """Least-squares rigid transform ``T_ref_est`` minimising ``sum |R p_est + t - p_ref|^2``.

    Umeyama (IEEE PAMI 1991, eqs. 34-43) without scale, in 2-D: ``Sigma = (1/n) sum
    (p_ref - mu_ref)(p_est - mu_est)^T = U D V^T``, ``R = U S V^T`` with
    ``S = diag(1, sign(det U det V))``, ``t = mu_ref - R mu_est``.

    For planar data this is evo's ``align()`` (3-D Umeyama) whenever the best fit is a proper
    rotation; evo can also return a 180-degree flip about an in-plane axis (a mirror image in the
    plane), which SE(2) cannot represent. Unlike evo, collinear points are accepted (a rank-1
    ``Sigma`` still fixes the rotation).

    Parameters
    ----------
    xy_est, xy_ref : arrays of shape (N, 2), corresponding points.

    Returns
    -------
    ndarray of shape (3,): ``[x_m, y_m, theta_rad]``.
    """
    x = np.asarray(xy_est, dtype=float)
    y = np.asarray(xy_ref, dtype=float)
    if x.shape != y.shape or x.ndim != 2 or x.shape[1] != 2:
        raise ValueError(f"align_se2 needs two (N, 2) arrays of the same shape, got {x.shape} and {y.shape}")
    mu_x, mu_y = x.mean(axis=0), y.mean(axis=0)
    cov = (y - mu_y).T @ (x - mu_x) / x.shape[0]  # (2, 2)
    u, d, vt = np.linalg.svd(cov)
    if not d[0] > np.finfo(float).eps:
        raise ValueError("alignment is degenerate: the points do not span a line")
    s = np.diag([1.0, -1.0 if np.linalg.det(u) * np.linalg.det(vt) < 0 else 1.0])
    r = u @ s @ vt
    t = mu_y - r @ mu_x
    return np.array([t[0], t[1], np.arctan2(r[1, 0], r[0, 0])])


def _check_same_length(traj_ref: Trajectory, traj_est: Trajectory) -> None:
    if len(traj_ref) != len(traj_est):
        raise ValueError(
            f"trajectories have {len(traj_ref)} and {len(traj_est)} poses; associate() them first"
        )
    if len(traj_ref) == 0:
        raise ValueError("trajectories are empty")


def ate(traj_ref: Trajectory, traj_est: Trajectory, align: bool = True) -> AteResult:
    """Absolute trajectory error: evo_ape's default (translation part), optionally SE(2)-aligned.

    ``e_i = |p_ref,i - (R p_est,i + t)|`` with ``(R, t) = align_se2(p_est, p_ref)`` when ``align``,
    else the identity.

    Parameters
    ----------
    traj_ref, traj_est : associated trajectories (same length, pose ``i`` of each at the same time;
        see :func:`associate`).
    align : bool, default=True
        Estimate ``T_ref_est`` (evo ``--align``) before measuring.
    """
    _check_same_length(traj_ref, traj_est)
    T = align_se2(traj_est.xy, traj_ref.xy) if align else np.zeros(3)
    est_xy = compose(T, traj_est.poses)[:, :2] if align else traj_est.xy
    d = est_xy - traj_ref.xy
    errors = np.sqrt(d[:, 0] * d[:, 0] + d[:, 1] * d[:, 1])
    s = ErrorStats.from_errors(errors)
    return AteResult(
        **AteResult._fields_from(s), T_ref_est=T, errors_m=errors, t_s=traj_ref.t_s.copy(), aligned=align,
    )


# ----------------------------------------------------------------------------- RPE
def _step_lengths(xy: FloatArray) -> FloatArray:
    d = xy[:-1] - xy[1:]
    return np.sqrt(np.add.reduce(d * d, axis=1))


def _pairs_by_path_consecutive(xy: FloatArray, delta_m: float) -> IntArray:
    """evo's ``filter_pairs_by_path`` (consecutive): a new pair ends at the first pose where the
    path length accumulated since the previous end reaches ``delta_m``.

    The length is summed afresh from each pair's start, in order (as evo does), so the pair ends
    agree with evo's even where a step sum lands exactly on ``delta_m``. The loop runs once per
    pair; each pass looks at a window of steps only.
    """
    steps = _step_lengths(xy)  # steps[k]: pose k -> k+1
    n_steps = steps.size
    total = np.concatenate([[0.0], np.cumsum(steps)])
    ends = [0]
    start = 0
    while start < n_steps:
        # The global cumulative sum estimates where the segment ends; a local sum confirms it.
        guess = int(np.searchsorted(total, total[start] + delta_m, side="left"))
        width = max(guess - start + 8, 16)
        while True:
            stop = min(start + width, n_steps)
            local = np.cumsum(steps[start:stop])
            hit = np.flatnonzero(local >= delta_m)
            if hit.size or stop == n_steps:
                break
            width *= 2
        if not hit.size:
            break
        start = start + int(hit[0]) + 1
        ends.append(start)
    e = np.asarray(ends, dtype=np.int64)
    return np.column_stack([e[:-1], e[1:]])


def _pairs_by_path_all(xy: FloatArray, delta_m: float, tol_m: float) -> IntArray:
    """evo's ``filter_pairs_by_path`` (all pairs): for every ``i``, the ``j > i`` whose path length
    from ``i`` is nearest ``delta_m`` (earliest on ties), kept if within ``tol_m``.

    Vectorised over ``i``: the path length is non-decreasing in ``j``, so the nearest lies beside
    the crossing found by ``searchsorted``; runs of equal length (standing still) are collapsed so
    the earliest ``j`` of a run is chosen, as ``argmin`` does.
    """
    dist = np.concatenate([[0.0], np.cumsum(_step_lengths(xy))])  # (N,)
    n = dist.size
    values, first = np.unique(dist, return_index=True)  # sorted distinct lengths, first pose of each
    last = np.concatenate([first[1:], [n]]) - 1  # last pose of each run
    i = np.arange(n - 1)
    run_i = np.searchsorted(values, dist[i])
    cross = np.searchsorted(values, dist[i] + delta_m, side="left")
    cand = cross[:, None] + np.arange(-2, 2)[None, :]  # (N-1, 4) run indices around the crossing
    valid = (cand >= run_i[:, None]) & (cand < values.size)
    cand_c = np.clip(cand, 0, values.size - 1)
    valid &= last[cand_c] > i[:, None]  # the run must hold a pose after i
    err = np.where(valid, np.abs((values[cand_c] - dist[i][:, None]) - delta_m), np.inf)
    best = np.argmin(err, axis=1)
    best_err = err[i, best]
    j = np.maximum(first[cand_c[i, best]], i + 1)
    keep = best_err <= tol_m
    return np.column_stack([i[keep], j[keep]]).astype(np.int64)


def rpe_pairs(
    traj: Trajectory,
    delta: float = 1,
    delta_unit: Literal["frames", "meters"] = "frames",
    all_pairs: bool = False,
    rel_delta_tol: float = 0.1,
) -> IntArray:
    """Index pairs ``(i, j)`` of ``traj`` ``delta`` apart, as evo's ``id_pairs_from_delta``.

    * ``frames``: ``j = i + delta``; consecutive pairs start at ``0, delta, 2 delta, ...``.
    * ``meters``: path length along ``traj``; consecutive pairs end where the length since the
      previous end first reaches ``delta``; all pairs take for each ``i`` the ``j`` whose length
      is nearest ``delta``, within ``delta * rel_delta_tol``.

    Returns
    -------
    ndarray of shape (K, 2), int.

    Raises
    ------
    ConfigError
        Bad ``delta`` or ``delta_unit``, or no pair is found.
    """
    n = len(traj)
    if delta_unit == "frames":
        if not (float(delta) > 0 and float(delta).is_integer()):
            raise ConfigError(f"delta ({delta!r}) must be a positive integer for delta_unit 'frames'")
        k = int(delta)
        if all_pairs:
            i = np.arange(max(n - k, 0), dtype=np.int64)
            pairs = np.column_stack([i, i + k])
        else:
            ids = np.arange(0, n, k, dtype=np.int64)
            pairs = np.column_stack([ids[:-1], ids[1:]])
    elif delta_unit == "meters":
        if not (np.isfinite(delta) and delta > 0):
            raise ConfigError(f"delta ({delta!r}) must be a finite number > 0 for delta_unit 'meters'")
        if n < 2:
            pairs = np.zeros((0, 2), dtype=np.int64)
        elif all_pairs:
            pairs = _pairs_by_path_all(traj.xy, float(delta), float(delta) * rel_delta_tol)
        else:
            pairs = _pairs_by_path_consecutive(traj.xy, float(delta))
    else:
        raise ConfigError(f"delta_unit ({delta_unit!r}) must be 'frames' or 'meters'")
    if pairs.shape[0] == 0:
        raise ConfigError(
            f"delta ({delta!r} {delta_unit}) gives no pose pair in a trajectory of {n} poses "
            f"({traj.path_length_m():.3f} m); use a smaller delta"
        )
    return pairs.astype(np.int64)


def rpe(
    traj_ref: Trajectory,
    traj_est: Trajectory,
    delta: float = 1,
    delta_unit: Literal["frames", "meters"] = "frames",
    all_pairs: bool = False,
    rel_delta_tol: float = 0.1,
    pairs_from_reference: bool = False,
) -> RpeResult:
    """Relative pose error (evo_rpe, translation part; rotation angle in degrees alongside).

    For each pair ``(i, j)`` from :func:`rpe_pairs`, ``E = (Q_i^-1 Q_j)^-1 (P_i^-1 P_j)`` (TUM
    RGB-D benchmark, eq. 1), with ``Q`` the reference and ``P`` the estimate poses;
    ``errors_m = |t(E)|``, ``rot_errors_deg = |theta(E)|``. RPE needs no alignment: it is invariant
    to a rigid transform of either trajectory.

    Parameters
    ----------
    traj_ref, traj_est : associated trajectories (same length, see :func:`associate`).
    delta : float, default=1
        Pair distance, in ``delta_unit``.
    delta_unit : {'frames', 'meters'}, default='frames'
    all_pairs : bool, default=False
        Every start pose instead of consecutive, non-overlapping pairs.
    rel_delta_tol : float, default=0.1
        Relative tolerance on the path length for ``meters`` with ``all_pairs``.
    pairs_from_reference : bool, default=False
        Pick the pairs along the reference path instead of the estimate's (evo's default is the
        estimate).
    """
    _check_same_length(traj_ref, traj_est)
    pairs = rpe_pairs(traj_ref if pairs_from_reference else traj_est, delta, delta_unit, all_pairs,
                      rel_delta_tol)
    i, j = pairs[:, 0], pairs[:, 1]
    q_rel = relative(traj_ref.poses[i], traj_ref.poses[j])
    p_rel = relative(traj_est.poses[i], traj_est.poses[j])
    E = relative(q_rel, p_rel)  # (K, 3)
    errors = np.hypot(E[:, 0], E[:, 1])
    rot_deg = np.degrees(np.abs(E[:, 2]))
    s = ErrorStats.from_errors(errors)
    return RpeResult(
        **RpeResult._fields_from(s), errors_m=errors, rot_errors_deg=rot_deg,
        rotation_deg=ErrorStats.from_errors(rot_deg), pairs=pairs, t_s=traj_ref.t_s[j].copy(),
        delta=delta, delta_unit=delta_unit, all_pairs=all_pairs,
    )
