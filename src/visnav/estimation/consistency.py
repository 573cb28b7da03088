"""Filter consistency: NEES and NIS with chi-square confidence bands (Bar-Shalom et al., 2001, Sec. 5.4)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.stats import chi2

from visnav.errors import ConfigError


def nees(error: ArrayLike, cov: ArrayLike) -> NDArray[np.float64]:
    """Normalised estimation error squared ``e^T P^-1 e``.

    Parameters
    ----------
    error : array of shape (d,) or (T, d): estimate minus truth (angles already wrapped).
    cov : array of shape (d, d) or (T, d, d).

    Returns
    -------
    ndarray of shape () or (T,)
    """
    e = np.asarray(error, dtype=float)
    P = np.asarray(cov, dtype=float)
    sol = np.linalg.solve(P, e[..., None])[..., 0]
    return np.sum(e * sol, axis=-1)


def nis(innovation: ArrayLike, innovation_cov: ArrayLike) -> NDArray[np.float64]:
    """Normalised innovation squared ``nu^T S^-1 nu``; same shapes as :func:`nees`."""
    return nees(innovation, innovation_cov)


def chi2_band(dof: int, n_runs: int = 1, probability: float = 0.95) -> tuple[float, float]:
    """Two-sided band for the average of ``n_runs`` independent NEES (or NIS) values of ``dof`` dimensions.

    ``n_runs * mean`` is chi-square with ``n_runs * dof`` degrees of freedom under consistency, so the
    band is ``chi2.ppf([(1-p)/2, (1+p)/2], n_runs*dof) / n_runs``.
    """
    if dof < 1 or n_runs < 1:
        raise ConfigError(f"dof ({dof}) and n_runs ({n_runs}) must be >= 1")
    if not 0.0 < probability < 1.0:
        raise ConfigError(f"probability ({probability}) must be in (0, 1)")
    lo, hi = chi2.ppf([(1 - probability) / 2, (1 + probability) / 2], n_runs * dof)
    return float(lo) / n_runs, float(hi) / n_runs


@dataclass(frozen=True)
class ConsistencyResult:
    """Average NEES/NIS over Monte Carlo runs at each time step, and how often it stays in the band.

    Attributes
    ----------
    mean : ndarray of shape (T,), the run-averaged statistic per step.
    band : (lower, upper) of the two-sided chi-square band.
    fraction_inside : share of time steps whose mean lies inside the band.
    """

    mean: NDArray[np.float64]
    band: tuple[float, float]
    fraction_inside: float

    @property
    def consistent(self) -> bool:
        """True when at least the band's probability of steps lie inside (minus a 5-point margin)."""
        return self.fraction_inside >= 0.90


def consistency_test(values: ArrayLike, dof: int, probability: float = 0.95) -> ConsistencyResult:
    """Monte Carlo consistency test over ``values`` of shape (n_runs, T) NEES or NIS samples."""
    v = np.atleast_2d(np.asarray(values, dtype=float))
    if np.any(~np.isfinite(v)):
        raise ValueError("NEES/NIS values contain NaN or infinite entries")
    lo, hi = chi2_band(dof, v.shape[0], probability)
    mean = v.mean(axis=0)
    inside = float(np.mean((mean >= lo) & (mean <= hi)))
    return ConsistencyResult(mean, (lo, hi), inside)
