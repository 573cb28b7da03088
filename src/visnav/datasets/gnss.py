"""GNSS fixes as a reference trajectory: WGS-84 latitude / longitude to a local metric frame (ENU).

:func:`geodetic_to_enu` converts geodetic coordinates to east-north-up metres about a reference point:
geodetic -> Earth-centred Earth-fixed (ECEF) with the WGS-84 ellipsoid (``a = 6378137 m``,
``f = 1 / 298.257223563``; ``N = a / sqrt(1 - e^2 sin^2 lat)``, ``X = (N + h) cos lat cos lon``,
``Y = (N + h) cos lat sin lon``, ``Z = (N (1 - e^2) + h) sin lat``), then the rotation of the ECEF
difference into the local tangent plane at the reference (Hofmann-Wellenhof et al., *GNSS*, 2008, Sec.
10.2.3). Exact at any distance (no flat-earth approximation); over a few hundred metres it agrees with
the equirectangular approximation to millimetres.

:func:`navsat_reference` turns a bag's ``sensor_msgs/NavSatFix`` arrays into the positions of a reference
(fixes with ``status < 0``, no fix, or a non-finite latitude / longitude dropped), about its first fix.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from visnav.errors import ConfigError

FloatArray = NDArray[np.float64]

__all__ = ["GnssReference", "geodetic_to_ecef", "geodetic_to_enu", "navsat_reference"]

WGS84_A_M = 6378137.0
WGS84_F = 1.0 / 298.257223563
_E2 = WGS84_F * (2.0 - WGS84_F)


def geodetic_to_ecef(lat_deg: ArrayLike, lon_deg: ArrayLike, alt_m: ArrayLike) -> FloatArray:
    """ECEF ``(X, Y, Z)`` [m] of WGS-84 latitude, longitude [deg] and ellipsoidal height [m], shape (N, 3)."""
    lat = np.deg2rad(np.asarray(lat_deg, dtype=float).reshape(-1))
    lon = np.deg2rad(np.asarray(lon_deg, dtype=float).reshape(-1))
    h = np.asarray(alt_m, dtype=float).reshape(-1)
    n = WGS84_A_M / np.sqrt(1.0 - _E2 * np.sin(lat) ** 2)
    return np.column_stack(
        [
            (n + h) * np.cos(lat) * np.cos(lon),
            (n + h) * np.cos(lat) * np.sin(lon),
            (n * (1.0 - _E2) + h) * np.sin(lat),
        ]
    )


def geodetic_to_enu(
    lat_deg: ArrayLike,
    lon_deg: ArrayLike,
    alt_m: ArrayLike,
    ref_lat_deg: float,
    ref_lon_deg: float,
    ref_alt_m: float,
) -> FloatArray:
    """East, north, up [m] of geodetic points about a reference point, shape (N, 3) (module notes)."""
    d = geodetic_to_ecef(lat_deg, lon_deg, alt_m) - geodetic_to_ecef(ref_lat_deg, ref_lon_deg, ref_alt_m)
    lat, lon = np.deg2rad(ref_lat_deg), np.deg2rad(ref_lon_deg)
    R = np.array(
        [
            [-np.sin(lon), np.cos(lon), 0.0],
            [-np.sin(lat) * np.cos(lon), -np.sin(lat) * np.sin(lon), np.cos(lat)],
            [np.cos(lat) * np.cos(lon), np.cos(lat) * np.sin(lon), np.sin(lat)],
        ]
    )
    return d @ R.T


@dataclass(frozen=True)
class GnssReference:
    """Fix positions in the local ENU frame of the first fix.

    Attributes
    ----------
    t_s : ndarray of shape (N,), seconds (the bag's clock).
    xy_m : ndarray of shape (N, 2), east and north [m].
    horizontal_std_m : ndarray of shape (N,), the receiver's horizontal standard deviation (NaN: unknown).
    origin_lat_lon_alt : (float, float, float), the first fix [deg, deg, m].
    n_dropped : int, fixes without a position (status < 0 or not finite).
    """

    t_s: FloatArray
    xy_m: FloatArray
    horizontal_std_m: FloatArray
    origin_lat_lon_alt: tuple[float, float, float]
    n_dropped: int


def navsat_reference(fixes: dict[str, FloatArray]) -> GnssReference:
    """The reference of :func:`visnav.datasets.bags.navsat_arrays` output (module notes)."""
    ok = (fixes["status"] >= 0) & np.isfinite(fixes["lat_deg"]) & np.isfinite(fixes["lon_deg"])
    alt = np.where(np.isfinite(fixes["alt_m"]), fixes["alt_m"], 0.0)
    if ok.sum() < 2:
        raise ConfigError(f"the NavSatFix topic has {int(ok.sum())} valid fixes; at least 2 are needed")
    t = fixes["t_s"][ok]
    order = np.argsort(t, kind="stable")
    t = t[order]
    keep = np.append(np.diff(t) > 0, True)
    idx = np.flatnonzero(ok)[order][keep]
    lat, lon, h = fixes["lat_deg"][idx], fixes["lon_deg"][idx], alt[idx]
    enu = geodetic_to_enu(lat, lon, h, lat[0], lon[0], h[0])
    return GnssReference(
        t[keep],
        enu[:, :2],
        fixes["horizontal_std_m"][idx],
        (float(lat[0]), float(lon[0]), float(h[0])),
        int((~ok).sum()),
    )
