"""The textbook dense EKF update, kept as the independent reference for tests and benchmarks.

This is what PythonRobotics and FilterPy do: build the full 1 x n (or m x n) H, then
``K = P H^T S^-1`` and ``P <- (I - K H) P``: O(n^3) through the n x n product, plus n x n temporaries.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]


def dense_update(
    x: FloatArray, P: FloatArray, innovation: FloatArray, H: FloatArray, R: FloatArray
) -> tuple[FloatArray, FloatArray]:
    """Return ``(x + K nu, (I - K H) P)`` for the dense m x n Jacobian ``H``."""
    S = H @ P @ H.T + R
    K = P @ H.T @ np.linalg.inv(S)
    x_new = x + K @ innovation
    P_new = (np.eye(P.shape[0]) - K @ H) @ P
    return x_new, P_new


def dense_joseph_update(
    x: FloatArray, P: FloatArray, innovation: FloatArray, H: FloatArray, R: FloatArray
) -> tuple[FloatArray, FloatArray]:
    """Joseph form ``(I - K H) P (I - K H)^T + K R K^T`` with dense matrices."""
    S = H @ P @ H.T + R
    K = P @ H.T @ np.linalg.inv(S)
    IKH = np.eye(P.shape[0]) - K @ H
    return x + K @ innovation, IKH @ P @ IKH.T + K @ R @ K.T
