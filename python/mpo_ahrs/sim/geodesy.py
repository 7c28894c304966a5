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


def _radii(lat_deg: float, alt_m: float) -> tuple[float, float]:
    """(M + h, (N + h) cos lat) in metres per radian of latitude / longitude at the site."""
    s2 = np.sin(np.radians(lat_deg)) ** 2
    m = WGS84_A * (1.0 - WGS84_E2) / (1.0 - WGS84_E2 * s2) ** 1.5
    n = WGS84_A / np.sqrt(1.0 - WGS84_E2 * s2)
    return m + alt_m, (n + alt_m) * np.cos(np.radians(lat_deg))


def ned_to_lla(pos_ned: np.ndarray, site: tuple[float, float, float]) -> np.ndarray:
    """(n, 3) NED metres from the site -> (n, 3) latitude deg, longitude deg, altitude m."""
    lat0, lon0, h0 = site
    r_lat, r_lon = _radii(lat0, h0)
    pos_ned = np.asarray(pos_ned, dtype=float)
    return np.column_stack((
        lat0 + np.degrees(pos_ned[:, 0] / r_lat),
        lon0 + np.degrees(pos_ned[:, 1] / r_lon),
        h0 - pos_ned[:, 2],
    ))


def lla_to_ned(lla: np.ndarray, site: tuple[float, float, float]) -> np.ndarray:
    """(n, 3) latitude deg, longitude deg, altitude m -> (n, 3) NED metres from the site."""
    lat0, lon0, h0 = site
    r_lat, r_lon = _radii(lat0, h0)
    lla = np.asarray(lla, dtype=float)
    return np.column_stack((
        np.radians(lla[:, 0] - lat0) * r_lat,
        np.radians(lla[:, 1] - lon0) * r_lon,
        h0 - lla[:, 2],
    ))


#: An interval between fixes longer than this many times the median interval is a gap, which the
#: velocity of ``velocity_from_positions`` does not difference across.
GAP_FACTOR = 3.0


def velocity_from_positions(t: np.ndarray, lla: np.ndarray) -> np.ndarray:
    """NED velocity (n, 3) m/s at each fix of a receiver that reports positions only.

    Central differences of the fixes before and after (``(p[k+1] - p[k-1]) / (t[k+1] - t[k-1])``,
    the chord of a constant-rate turn, parallel to the velocity at the middle fix), with the WGS-84
    radii of curvature at each fix; one-sided at the ends and beside a gap (an interval above
    ``GAP_FACTOR`` times the median). A single fix has no velocity: zeros.
    """
    t = np.asarray(t, dtype=float)
    lla = np.asarray(lla, dtype=float)
    n = len(t)
    if n < 2:
        return np.zeros((n, 3))
    dt = np.diff(t)
    ok = dt <= GAP_FACTOR * np.median(dt)
    left = np.concatenate(([False], ok))  # the interval before fix k is usable
    right = np.concatenate((ok, [False]))
    neither = ~left & ~right
    left[neither] = np.arange(n)[neither] > 0  # isolated fix: difference with what exists
    right[neither] = np.arange(n)[neither] < n - 1
    k = np.arange(n)
    before = np.where(left, k - 1, k)
    after = np.where(right, k + 1, k)
    r_lat, r_lon = _radii(lla[:, 0], lla[:, 2])
    dlat = np.radians(lla[after, 0] - lla[before, 0])
    dlon = np.radians((lla[after, 1] - lla[before, 1] + 180.0) % 360.0 - 180.0)
    span = (t[after] - t[before])[:, None]
    return np.column_stack((dlat * r_lat, dlon * r_lon, lla[before, 2] - lla[after, 2])) / span
