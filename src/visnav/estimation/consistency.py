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
    """Bar-Shalom's Monte Carlo consistency test (Bar-Shalom, Li & Kirubarajan 2001, Sec. 5.4.2).

    With ``N`` runs of ``T`` steps of a ``dof``-dimensional NEES (or NIS), under consistency:

    - **per step** ``k``, the run average ``mean[k] = (1/N) sum_i eps_i(k)`` has ``N * mean[k]`` chi-square
      with ``N * dof`` degrees of freedom, so its two-sided band is ``chi2.ppf([a, 1-a], N*dof) / N``
      (``step_band``); a consistent filter keeps about ``probability`` of the steps inside it;
    - **over time**, the average of all ``N * T`` values (``time_average``) has the band
      ``chi2.ppf([a, 1-a], N*T*dof) / (N*T)`` (``time_average_band``). That band assumes the steps are
      independent; a filter's errors are correlated in time, so it is narrower than the spread of a real
      filter's time average and is a necessary, not a sufficient, check.

    Attributes
    ----------
    mean : ndarray of shape (T,), the run-averaged statistic per step.
    band : (lower, upper), the per-step band (``step_band``).
    fraction_inside : share of the steps whose ``mean`` lies inside ``band``.
    probability : the band's probability (two-sided).
    n_runs, n_steps, dof : N, T and the dimension.
    time_average : mean of all N * T values.
    time_average_band : (lower, upper) band of ``time_average``.
    """

    mean: NDArray[np.float64]
    band: tuple[float, float]
    fraction_inside: float
    probability: float = 0.95
    n_runs: int = 1
    n_steps: int = 1
    dof: int = 1
    time_average: float = float("nan")
    time_average_band: tuple[float, float] = (float("nan"), float("nan"))

    @property
    def step_band(self) -> tuple[float, float]:
        return self.band

    def is_consistent(self, tolerance: float = 0.05) -> bool:
        """True when at least ``probability - tolerance`` of the steps lie inside the per-step band."""
        return self.fraction_inside >= self.probability - tolerance

    @property
    def consistent(self) -> bool:
        """:meth:`is_consistent` with the default tolerance of 5 points below ``probability``."""
        return self.is_consistent()

    @property
    def time_average_inside(self) -> bool:
        lo, hi = self.time_average_band
        return lo <= self.time_average <= hi

    def summary(self) -> dict[str, float | int | list[float] | bool]:
        """The figures a report shows, named for what they are."""
        return {
            "n_runs": self.n_runs,
            "n_steps": self.n_steps,
            "dof": self.dof,
            "probability": self.probability,
            "step_band": list(self.band),
            "fraction_of_steps_inside_step_band": self.fraction_inside,
            "time_average": self.time_average,
            "time_average_band": list(self.time_average_band),
            "time_average_inside_band": self.time_average_inside,
        }


def consistency_test(values: ArrayLike, dof: int, probability: float = 0.95) -> ConsistencyResult:
    """Monte Carlo consistency test over ``values`` of shape (n_runs, T) NEES or NIS samples.

    A 1-D input is one run. See :class:`ConsistencyResult` for the two bands it reports.
    """
    v = np.atleast_2d(np.asarray(values, dtype=float))
    if v.size == 0:
        raise ConfigError("consistency_test needs at least one NEES/NIS value")
    if np.any(~np.isfinite(v)):
        raise ValueError("NEES/NIS values contain NaN or infinite entries")
    n_runs, n_steps = v.shape
    lo, hi = chi2_band(dof, n_runs, probability)
    mean = v.mean(axis=0)
    inside = float(np.mean((mean >= lo) & (mean <= hi)))
    return ConsistencyResult(
        mean=mean,
        band=(lo, hi),
        fraction_inside=inside,
        probability=probability,
        n_runs=n_runs,
        n_steps=n_steps,
        dof=dof,
        time_average=float(v.mean()),
        time_average_band=chi2_band(dof, n_runs * n_steps, probability),
    )
