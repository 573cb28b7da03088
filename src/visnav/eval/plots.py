"""Evaluation figures, written as PNG files atomically.

Figures are built on :class:`matplotlib.figure.Figure` directly (no ``pyplot``, no global state,
no GUI backend), rendered to bytes and written with :func:`visnav.io.atomic_write_bytes`.
All coordinates are world-frame metres.
"""

from __future__ import annotations

from collections.abc import Mapping
from io import BytesIO
from pathlib import Path

import numpy as np
from matplotlib.collections import LineCollection
from matplotlib.figure import Figure
from numpy.typing import ArrayLike, NDArray
from scipy.stats import chi2

from visnav.io import atomic_write_bytes
from visnav.trajectory import Trajectory

__all__ = [
    "covariance_ellipse",
    "covariance_ellipses",
    "ellipse_scale",
    "plot_trajectories",
    "plot_errors_over_time",
    "save_figure",
]

FloatArray = NDArray[np.float64]


# ----------------------------------------------------------------------------- ellipses
def ellipse_scale(n_sigma: float | None = None, probability: float = 0.95) -> float:
    """Radius ``k`` (in standard deviations) of the 2-D confidence ellipse ``x^T P^-1 x = k^2``.

    ``k = n_sigma`` if given, else ``k = sqrt(chi2.ppf(probability, df=2))`` so that a Gaussian
    sample falls inside with ``probability`` (e.g. 0.95 -> k = 2.448).
    """
    if n_sigma is not None:
        if not (np.isfinite(n_sigma) and n_sigma > 0):
            raise ValueError(f"n_sigma ({n_sigma!r}) must be a finite number > 0")
        return float(n_sigma)
    if not 0.0 < probability < 1.0:
        raise ValueError(f"probability ({probability!r}) must be in (0, 1)")
    return float(np.sqrt(chi2.ppf(probability, df=2)))


def covariance_ellipses(
    means: ArrayLike,
    covs: ArrayLike,
    n_sigma: float | None = None,
    probability: float = 0.95,
    num_points: int = 64,
) -> FloatArray:
    """Closed polylines of the confidence ellipses of several 2-D Gaussians.

    Point ``k`` of ellipse ``l`` is ``mean_l + k_s V_l sqrt(L_l) [cos a_k, sin a_k]`` with
    ``P_l = V_l L_l V_l^T`` and ``k_s`` from :func:`ellipse_scale`.

    Parameters
    ----------
    means : array of shape (L, 2), metres.
    covs : array of shape (L, 2, 2), m^2, symmetric positive semi-definite.
    n_sigma, probability : the size; see :func:`ellipse_scale`.
    num_points : int, default=64, points per ellipse; the first is repeated at the end.

    Returns
    -------
    ndarray of shape (L, num_points + 1, 2).
    """
    mu = np.asarray(means, dtype=float).reshape(-1, 2)
    P = np.asarray(covs, dtype=float).reshape(-1, 2, 2)
    if mu.shape[0] != P.shape[0]:
        raise ValueError(f"{mu.shape[0]} means but {P.shape[0]} covariances")
    if not (np.all(np.isfinite(P)) and np.all(np.isfinite(mu))):
        raise ValueError("means and covariances must be finite")
    scale_p = np.maximum(np.abs(P).max(axis=(1, 2)), np.finfo(float).tiny) if P.size else np.ones(0)
    if np.any(np.abs(P[:, 0, 1] - P[:, 1, 0]) > 1e-9 * scale_p):
        raise ValueError("covariances must be symmetric")
    lam, V = np.linalg.eigh(0.5 * (P + np.swapaxes(P, 1, 2)))  # (L, 2), (L, 2, 2)
    if np.any(lam < -1e-9 * scale_p[:, None]):
        raise ValueError("covariances must be positive semi-definite")
    k = ellipse_scale(n_sigma, probability)
    a = np.linspace(0.0, 2.0 * np.pi, num_points + 1)
    a[-1] = 0.0  # close exactly
    circle = np.stack([np.cos(a), np.sin(a)], axis=-1)  # (K, 2)
    A = V * (k * np.sqrt(np.clip(lam, 0.0, None)))[:, None, :]  # (L, 2, 2): columns V_i sqrt(l_i) k
    return mu[:, None, :] + np.einsum("lij,kj->lki", A, circle)


def covariance_ellipse(
    mean: ArrayLike,
    cov: ArrayLike,
    n_sigma: float | None = None,
    probability: float = 0.95,
    num_points: int = 64,
) -> FloatArray:
    """Closed polyline of the confidence ellipse of one 2-D Gaussian: shape (num_points + 1, 2).

    ``mean`` (2,) metres, ``cov`` (2, 2) m^2; see :func:`covariance_ellipses`.
    """
    return covariance_ellipses(np.reshape(mean, (1, 2)), np.reshape(cov, (1, 2, 2)), n_sigma,
                               probability, num_points)[0]


# ----------------------------------------------------------------------------- saving
def save_figure(path: str | Path, fig: Figure, dpi: int = 120) -> Path:
    """Render ``fig`` to PNG in memory and write it to ``path`` atomically."""
    buf = BytesIO()
    fig.savefig(buf, format="png", dpi=dpi, bbox_inches="tight")
    return atomic_write_bytes(path, buf.getvalue())


# ----------------------------------------------------------------------------- figures
def plot_trajectories(
    path: str | Path,
    trajectories: Mapping[str, Trajectory],
    title: str = "",
    segments: ArrayLike | None = None,
    landmarks: ArrayLike | None = None,
    landmark_covariances: ArrayLike | None = None,
    *,
    landmarks_true: ArrayLike | None = None,
    points: Mapping[str, ArrayLike] | None = None,
    probability: float = 0.95,
    show_start: bool = True,
    figsize: tuple[float, float] = (7.0, 7.0),
    dpi: int = 120,
) -> Path:
    """Top view of trajectories, walls and landmarks, saved as PNG.

    Parameters
    ----------
    path : the PNG file to write.
    trajectories : label -> Trajectory, drawn as lines in the order given (first = reference).
    title : figure title.
    segments : array of shape (M, 4), optional, walls ``(x0, y0, x1, y1)`` in metres.
    landmarks : array of shape (L, 2), optional, estimated landmark positions.
    landmark_covariances : array of shape (L, 2, 2), optional, their covariances (m^2), drawn as
        ``probability`` confidence ellipses.
    landmarks_true : array of shape (L', 2), optional, true landmark positions.
    points : label -> array of shape (K, 2), optional, further point sets to scatter.
    probability : float, default=0.95, ellipse confidence level.
    show_start : bool, default=True, mark each trajectory's first pose.

    Returns
    -------
    The path written.
    """
    fig = Figure(figsize=figsize)
    ax = fig.add_subplot()
    if segments is not None:
        seg = np.asarray(segments, dtype=float).reshape(-1, 4)
        if seg.size:
            ax.add_collection(LineCollection(list(seg.reshape(-1, 2, 2)), colors="0.25", linewidths=1.5,
                                             label="walls"))
    for label, traj in trajectories.items():
        (line,) = ax.plot(traj.xy[:, 0], traj.xy[:, 1], linewidth=1.3, label=label)
        if show_start and len(traj):
            ax.plot(traj.xy[0, 0], traj.xy[0, 1], marker="o", color=line.get_color(), markersize=5)
    if landmarks_true is not None:
        lt = np.asarray(landmarks_true, dtype=float).reshape(-1, 2)
        ax.scatter(lt[:, 0], lt[:, 1], marker="*", s=60, c="k", label="landmarks (true)", zorder=3)
    if landmarks is not None:
        lm = np.asarray(landmarks, dtype=float).reshape(-1, 2)
        ax.scatter(lm[:, 0], lm[:, 1], marker="+", s=50, c="tab:red", label="landmarks", zorder=4)
        if landmark_covariances is not None:
            cov = np.asarray(landmark_covariances, dtype=float).reshape(-1, 2, 2)
            if cov.shape[0] != lm.shape[0]:
                raise ValueError(f"{lm.shape[0]} landmarks but {cov.shape[0]} covariances")
            ell = covariance_ellipses(lm, cov, probability=probability)
            ax.add_collection(LineCollection(list(ell), colors="tab:red", linewidths=0.8, alpha=0.7,
                                             label=f"{probability:.0%} ellipses"))
    elif landmark_covariances is not None:
        raise ValueError("landmark_covariances given without landmarks")
    for label, pts in (points or {}).items():
        p = np.asarray(pts, dtype=float).reshape(-1, 2)
        size = 12.0 if len(p) < 500 else 1.0  # dense clouds (scan points) need small markers
        ax.scatter(p[:, 0], p[:, 1], s=size, label=label, zorder=3, linewidths=0,
                   alpha=1.0 if len(p) < 500 else 0.5)
    ax.set_aspect("equal", adjustable="datalim")
    ax.autoscale_view()
    ax.grid(True, alpha=0.4)
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    if title:
        ax.set_title(title)
    if ax.get_legend_handles_labels()[0]:
        ax.legend(loc="best", fontsize="small")
    return save_figure(path, fig, dpi=dpi)


def plot_errors_over_time(
    path: str | Path,
    t: ArrayLike | None,
    errors: Mapping[str, ArrayLike | tuple[ArrayLike, ArrayLike]],
    title: str = "",
    ylabel: str = "error [m]",
    *,
    figsize: tuple[float, float] = (8.0, 4.0),
    dpi: int = 120,
) -> Path:
    """Error curves against time, saved as PNG.

    Parameters
    ----------
    path : the PNG file to write.
    t : array of shape (N,), seconds, shared by the series given as plain arrays; may be None if
        every series carries its own times.
    errors : label -> errors of shape (N,), or label -> ``(t_k, e_k)`` with its own time stamps
        (e.g. RPE errors at the pair ends).
    ylabel : y-axis label, with its unit.

    Returns
    -------
    The path written.
    """
    fig = Figure(figsize=figsize)
    ax = fig.add_subplot()
    t_shared = None if t is None else np.asarray(t, dtype=float).reshape(-1)
    for label, series in errors.items():
        if isinstance(series, tuple):
            ts, e = (np.asarray(s, dtype=float).reshape(-1) for s in series)
        else:
            if t_shared is None:
                raise ValueError(f"series {label!r} has no time stamps and t is None")
            ts, e = t_shared, np.asarray(series, dtype=float).reshape(-1)
        if ts.shape != e.shape:
            raise ValueError(f"series {label!r}: {ts.size} time stamps but {e.size} errors")
        ax.plot(ts, e, linewidth=1.0, label=label)
    ax.grid(True, alpha=0.4)
    ax.set_xlabel("t [s]")
    ax.set_ylabel(ylabel)
    if title:
        ax.set_title(title)
    if ax.get_legend_handles_labels()[0]:
        ax.legend(loc="best", fontsize="small")
    return save_figure(path, fig, dpi=dpi)
