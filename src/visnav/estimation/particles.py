"""Weighted particle sets with log-space weights, systematic resampling and moments."""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.special import logsumexp

from visnav.errors import ConfigError

FloatArray = NDArray[np.float64]


def systematic_resample(weights: ArrayLike, rng: np.random.Generator) -> NDArray[np.intp]:
    """Indices drawn by systematic (low-variance) resampling: one uniform draw, N evenly spaced pointers.

    Parameters
    ----------
    weights : array of shape (N,), non-negative, summing to 1 (normalised here if not).
    """
    w = np.asarray(weights, dtype=float)
    total = w.sum()
    if w.ndim != 1 or w.size == 0 or not np.isfinite(total) or total <= 0 or np.any(w < 0):
        raise ValueError("weights must be a non-empty 1-D array of non-negative numbers with a positive sum")
    n = w.size
    positions = (rng.random() + np.arange(n)) / n
    cumulative = np.cumsum(w / total)
    cumulative[-1] = 1.0  # guard against round-off leaving the last pointer unmatched
    return np.searchsorted(cumulative, positions, side="right").clip(max=n - 1)


class ParticleSet:
    """N states of dimension d with log-weights.

    Parameters
    ----------
    states : array of shape (N, d)
    log_weights : array of shape (N,), optional (uniform by default); need not be normalised.
    angular_dims : indices of state components that are angles (their mean is circular).
    """

    def __init__(
        self, states: ArrayLike, log_weights: ArrayLike | None = None, *, angular_dims: tuple[int, ...] = ()
    ) -> None:
        s = np.array(states, dtype=float)
        if s.ndim != 2 or s.shape[0] == 0:
            raise ConfigError(f"states must have shape (N > 0, d), got {s.shape}")
        if not np.all(np.isfinite(s)):
            raise ValueError("particle states contain NaN or infinite values")
        self.states = s
        lw = np.zeros(s.shape[0]) if log_weights is None else np.array(log_weights, dtype=float)
        if lw.shape != (s.shape[0],):
            raise ConfigError(f"log_weights must have shape ({s.shape[0]},), got {lw.shape}")
        self.log_weights = lw
        self.angular_dims = tuple(angular_dims)
        self.normalize()

    def __len__(self) -> int:
        return int(self.states.shape[0])

    @property
    def weights(self) -> FloatArray:
        """Normalised weights, shape (N,)."""
        return np.exp(self.log_weights)

    def normalize(self) -> None:
        """Shift log-weights so that the weights sum to 1 (log-sum-exp, no underflow)."""
        total = logsumexp(self.log_weights)
        if not np.isfinite(total):
            raise ValueError("all particle weights are zero (or NaN): the set has collapsed")
        self.log_weights = self.log_weights - total

    def reweight(self, log_likelihood: ArrayLike) -> None:
        """Multiply weights by ``exp(log_likelihood)`` (shape (N,)) and renormalise."""
        ll = np.asarray(log_likelihood, dtype=float)
        if ll.shape != self.log_weights.shape:
            raise ValueError(f"log_likelihood must have shape {self.log_weights.shape}, got {ll.shape}")
        if np.any(np.isnan(ll)):
            raise ValueError("log_likelihood contains NaN")
        self.log_weights = self.log_weights + ll
        self.normalize()

    def effective_sample_size(self) -> float:
        """``1 / sum(w_i^2)``: N for uniform weights, 1 when one particle holds all the weight."""
        return float(np.exp(-logsumexp(2.0 * self.log_weights)))

    def resample(self, rng: np.random.Generator) -> None:
        """Systematic resampling; afterwards the weights are uniform."""
        idx = systematic_resample(self.weights, rng)
        self.states = self.states[idx]
        self.log_weights = np.full(len(idx), -np.log(len(idx)))

    def mean(self) -> FloatArray:
        """Weighted mean, shape (d,); angular components use the circular mean."""
        w = self.weights
        m = w @ self.states
        for i in self.angular_dims:
            m[i] = np.arctan2(w @ np.sin(self.states[:, i]), w @ np.cos(self.states[:, i]))
        return m

    def covariance(self) -> FloatArray:
        """Weighted covariance, shape (d, d) (angular deviations wrapped)."""
        w = self.weights
        d = self.states - self.mean()
        for i in self.angular_dims:
            d[:, i] = (d[:, i] + np.pi) % (2 * np.pi) - np.pi
        return (d * w[:, None]).T @ d
