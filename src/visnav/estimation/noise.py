"""Gaussian noise descriptions: build covariances from standard deviations, never from bare matrices."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from visnav.errors import ConfigError


@dataclass(frozen=True)
class Noise:
    """Zero-mean Gaussian noise with covariance ``cov`` of shape (d, d).

    Build with :meth:`from_sigmas` (standard deviations, as GTSAM's ``noiseModel.Diagonal.Sigmas``)
    or :meth:`from_covariance` (a full, symmetric positive-definite matrix).
    """

    cov: NDArray[np.float64]

    def __post_init__(self) -> None:
        c = np.array(self.cov, dtype=float, ndmin=2)
        if c.ndim != 2 or c.shape[0] != c.shape[1]:
            raise ConfigError(f"noise covariance must be square, got shape {c.shape}")
        if not np.all(np.isfinite(c)):
            raise ConfigError("noise covariance contains NaN or infinite values")
        if not np.allclose(c, c.T, rtol=1e-9, atol=1e-12):
            raise ConfigError("noise covariance must be symmetric")
        try:
            np.linalg.cholesky(c)
        except np.linalg.LinAlgError:
            raise ConfigError("noise covariance must be positive definite") from None
        c.setflags(write=False)
        object.__setattr__(self, "cov", c)

    @classmethod
    def from_sigmas(cls, *sigmas: float | ArrayLike) -> Noise:
        """Diagonal noise from standard deviations, e.g. ``Noise.from_sigmas(0.05, np.deg2rad(2))``."""
        s = np.concatenate([np.atleast_1d(np.asarray(v, dtype=float)) for v in sigmas])
        if s.size == 0 or np.any(~np.isfinite(s)) or np.any(s <= 0):
            raise ConfigError(f"noise sigmas ({s.tolist()}) must be finite and > 0")
        return cls(np.diag(s**2))

    @classmethod
    def from_covariance(cls, cov: ArrayLike) -> Noise:
        return cls(np.asarray(cov, dtype=float))

    @property
    def dim(self) -> int:
        return int(self.cov.shape[0])

    @property
    def sigmas(self) -> NDArray[np.float64]:
        """Marginal standard deviations, shape (d,)."""
        return np.sqrt(np.diag(self.cov))

    def sample(self, rng: np.random.Generator, size: int | None = None) -> NDArray[np.float64]:
        """Draw samples of shape (d,) or (size, d) from ``rng``."""
        return rng.multivariate_normal(np.zeros(self.dim), self.cov, size=size, method="cholesky")
