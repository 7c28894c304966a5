"""Local NED position <-> latitude/longitude/altitude about the site, as the simulator defines it.

The simulated navigation frame is a flat local-level NED frame at the site (earth rate and transport
rate neglected, as in SYSTEM.md section 3). GPS coordinates are defined from it by the tangent-plane
linearisation with the WGS-84 radii of curvature at the site: lat = lat0 + n / (M0 + h0),
lon = lon0 + e / ((N0 + h0) cos lat0), alt = h0 - d. These two functions are exact inverses.
"""

from __future__ import annotations

import numpy as np

WGS84_A = 6378137.0
WGS84_F = 1.0 / 298.257223563
WGS84_E2 = WGS84_F * (2.0 - WGS84_F)


def metres_per_radian(lat_deg: float | np.ndarray, alt_m: float | np.ndarray) -> tuple[float, float]:
    """(M + h, (N + h) cos lat) in metres per radian of latitude / longitude at a latitude (deg)
    and altitude (m), elementwise for arrays."""
    s2 = np.sin(np.radians(lat_deg)) ** 2
    m = WGS84_A * (1.0 - WGS84_E2) / (1.0 - WGS84_E2 * s2) ** 1.5
    n = WGS84_A / np.sqrt(1.0 - WGS84_E2 * s2)
    return m + alt_m, (n + alt_m) * np.cos(np.radians(lat_deg))


def ned_to_lla(pos_ned: np.ndarray, site: tuple[float, float, float]) -> np.ndarray:
    """(n, 3) NED metres from the site -> (n, 3) latitude deg, longitude deg, altitude m."""
    lat0, lon0, h0 = site
    r_lat, r_lon = metres_per_radian(lat0, h0)
    pos_ned = np.asarray(pos_ned, dtype=float)
    return np.column_stack((
        lat0 + np.degrees(pos_ned[:, 0] / r_lat),
        lon0 + np.degrees(pos_ned[:, 1] / r_lon),
        h0 - pos_ned[:, 2],
    ))


def lla_to_ned(lla: np.ndarray, site: tuple[float, float, float]) -> np.ndarray:
    """(n, 3) latitude deg, longitude deg, altitude m -> (n, 3) NED metres from the site."""
    lat0, lon0, h0 = site
    r_lat, r_lon = metres_per_radian(lat0, h0)
    lla = np.asarray(lla, dtype=float)
    return np.column_stack((
        np.radians(lla[:, 0] - lat0) * r_lat,
        np.radians(lla[:, 1] - lon0) * r_lon,
        h0 - lla[:, 2],
    ))
