"""GPS velocity for position-only receivers (NMEA GGA, a position column without velocity).

The estimators take a GPS velocity with every fix. A receiver that reports positions only gets
it here, inside the library, the same way for every reader and for the simulator: central
differences of consecutive fixes in the local north-east-down frame at each fix (WGS-84 radii of
curvature), one-sided at the ends of a run of fixes, never across a gap longer than
``max_interval_s``. A fix with no neighbour within that interval has no velocity: it is left out
of the GPS stream and counted in the log's metadata.
"""

from __future__ import annotations

import numpy as np

from .log import LogError, SensorLog
from .sim.geodesy import metres_per_radian

__all__ = ["velocity_from_positions", "derive_gps_velocity", "GAP_FACTOR"]

#: Default largest interval differenced, in median fix intervals: one missed fix still differences.
GAP_FACTOR = 2.5


def velocity_from_positions(t: np.ndarray, lla: np.ndarray, max_interval_s: float | None = None
                            ) -> tuple[np.ndarray, np.ndarray]:
    """NED velocity (n, 3) m/s at fixes ``t`` (s, increasing) with positions ``lla`` (n, 3:
    latitude deg, longitude deg, altitude m): ``(p[k+1] - p[k-1]) / (t[k+1] - t[k-1])`` where both
    neighbours lie within ``max_interval_s`` (default ``GAP_FACTOR`` x the median interval), the
    one-sided difference where only one does. Returns the velocity and the mask of fixes that had
    a neighbour (the velocity of the others is zero and must not be used)."""
    t = np.asarray(t, dtype=float).reshape(-1)
    lla = np.asarray(lla, dtype=float).reshape(-1, 3)
    n = len(t)
    vel, ok = np.zeros((n, 3)), np.zeros(n, dtype=bool)
    if n < 2:
        return vel, ok
    dt = np.diff(t)
    if max_interval_s is None:
        max_interval_s = GAP_FACTOR * float(np.median(dt))
    # Displacement of each interval in the NED frame at its midpoint.
    r_lat, r_lon = metres_per_radian(0.5 * (lla[1:, 0] + lla[:-1, 0]), 0.5 * (lla[1:, 2] + lla[:-1, 2]))
    step = np.column_stack((np.radians(np.diff(lla[:, 0])) * r_lat,
                            np.radians(np.diff(lla[:, 1])) * r_lon, -np.diff(lla[:, 2])))
    usable = dt <= max_interval_s
    before = np.r_[False, usable]  # interval k-1 -> k usable
    after = np.r_[usable, False]  # interval k -> k+1 usable
    num, den = np.zeros((n, 3)), np.zeros(n)
    num[before] += step[usable]
    den[before] += dt[usable]
    num[after] += step[usable]
    den[after] += dt[usable]
    ok = before | after
    vel[ok] = num[ok] / den[ok, None]
    return vel, ok


def derive_gps_velocity(log: SensorLog, max_interval_s: float | None = None) -> SensorLog:
    """The log (a copy) with its GPS velocity columns derived from its positions (see
    ``velocity_from_positions``); fixes without a neighbour within the interval are left out and
    counted in ``meta["gps_velocity"]``."""
    if "gps" not in log or len(log["gps"]) == 0:
        return log
    g = log["gps"]
    if len(g) < 2:
        raise LogError(f"{log.meta.get('source', '<memory>')}: gps stream: a velocity from positions needs at "
                       f"least two fixes, the log has {len(g)}")
    vel, ok = velocity_from_positions(g.t, g.data[:, :3], max_interval_s)
    out = SensorLog(dict(log.streams), dict(log.meta))
    out.add("gps", g.t[ok], np.hstack((g.data[ok, :3], vel[ok])))
    out.meta["gps_velocity"] = {"source": "derived from positions (central differences)",
                                "isolated_fixes_left_out": int(np.count_nonzero(~ok))}
    return out
