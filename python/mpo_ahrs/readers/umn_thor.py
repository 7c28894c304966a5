"""UMN UAV flight-data reader: MATLAB v5 file with a struct ``flight_data`` (e.g. the Thor flights).

The UMN data are in the project's frames: body FRD, ``ax ay az`` specific force in m/s^2
(about (0, 0, −9.8) level at rest), ``p q r`` in rad/s, NED GPS velocity, and the onboard GPS/INS
filter's Z-Y-X Euler angles ``phi theta psi`` (rad, body-to-NED), converted here to quaternions.

The logged IMU is not the sensor's output: from its first valid solution on, the onboard filter
subtracts its bias estimates (``p_bias``... ``az_bias``, logged as 0 before) from ``p q r ax ay
az``, so the logged gyro steps at that instant (flight 75: ``p`` at rest −0.0199 rad/s before,
−0.0078 after, with ``p_bias`` −0.0131). ``imu="raw"`` (default) adds the estimates back: one
consistent sensor stream, whose biases the estimators must find themselves.

The magnetometer ``hx hy hz`` is normalised (unit norm), so only its direction is known; it is
scaled by the local field strength ``mag_field_ut`` to give µT-sized values
(``meta["mag_normalised"]``). It is neither calibrated nor in the body frame: a sphere fit
(no reference needed) puts its centre 1.3 field radii off the origin (hard iron), and of the 24
axis maps only ``(x, −y, −z)`` gives a constant dip angle against the accelerometer (67.5°, WMM
69.6° at the site); with it the field rotated to NED by the onboard attitude is constant. So the
reader maps ``(x, −y, −z)`` and sets ``meta["mag_calibrated"] = False``: calibrate it before use
(the onboard GPS/INS filter does not use it at all).

GPS values are held between the 1 Hz fixes: a fix is new wherever ``GPS_TOW`` (GPS time of week)
changes, and only new fixes become GPS samples.
"""

from __future__ import annotations

import io
from pathlib import Path
from typing import Any

import numpy as np

from ..log import SensorLog
from ..rotations import euler_to_quat
from ._common import add_stream, changed_rows, check_file, fail, guarded
from ._matfile import check_mat5

__all__ = ["read_thor", "airborne_span"]

_IMU_FIELDS = ("p", "q", "r", "ax", "ay", "az")
#: Total geomagnetic field at the Thor flights' site (45.33° N, 93.23° W): WMM2015 gives 55.64 µT
#: at 2015.0, decreasing about 0.12 µT a year, so about 55.9 µT in October 2012.
THOR_SITE_FIELD_UT = 55.9
#: Declination there (WMM2015: 0.35° E at 2015.0, decreasing about 0.07° a year): about 0.5° E.
THOR_SITE_DECLINATION_DEG = 0.5
_GPS_FIELDS = ("lat", "lon", "alt", "vn", "ve", "vd", "GPS_TOW")
#: The onboard filter's bias estimates, subtracted from ``_IMU_FIELDS`` before logging.
_BIAS_FIELDS = ("p_bias", "q_bias", "r_bias", "ax_bias", "ay_bias", "az_bias")
#: Body FRD axes of the logged magnetometer axes (see the module docstring for the evidence).
MAG_AXES = np.array([1.0, -1.0, -1.0])


def airborne_span(t_fix: np.ndarray, speed: np.ndarray, threshold_mps: float) -> tuple[float, float] | None:
    """First and last fix time (s) with ground speed above ``threshold_mps``, or None.

    A fixed-wing aircraft is on the ground (parked or taxiing) below its take-off speed and
    airborne above it, so the first and last fast fixes bracket the flight (take-off roll and
    landing roll-out included to within a second).
    """
    fast = np.flatnonzero(speed > threshold_mps)
    if len(fast) == 0:
        return None
    return float(t_fix[fast[0]]), float(t_fix[fast[-1]])


def _info(mat: dict[str, Any]) -> dict[str, Any]:
    info = mat.get("flight_info")
    if info is None or not hasattr(info, "_fieldnames"):
        return {}
    out: dict[str, Any] = {}
    for k in info._fieldnames:
        v = getattr(info, k)
        if isinstance(v, np.ndarray) and v.size == 1:
            v = v.item()
        out[k] = v if isinstance(v, (str, int, float)) else str(v)  # JSON-able meta
    return out


@guarded("UMN flight-data MAT")
def read_thor(
    path: str | Path,
    *,
    airborne_only: bool = False,
    airborne_speed_mps: float = 8.0,
    mag_field_ut: float = THOR_SITE_FIELD_UT,
    declination_deg: float = THOR_SITE_DECLINATION_DEG,
    imu: str = "raw",
) -> SensorLog:
    """Read a UMN ``flight_data`` MAT file (times in s on the flight computer's clock).

    ``meta["airborne_span_s"]`` is ``[t_takeoff, t_landing]``, detected from the GPS ground speed
    crossing ``airborne_speed_mps``; ``airborne_only=True`` keeps only the samples in that span.
    The reference (``ref``) is the aircraft's own GPS/INS filter, not an independent measurement,
    from its first valid solution (``navValid == 0``) on; later spans flagged invalid (GPS
    outages, during which its attitude coasts on the gyroscopes) are kept and listed in
    ``meta["ref_coasting_spans_s"]``. ``mag_field_ut`` scales the normalised magnetometer;
    ``declination_deg`` (degrees east, default the site's) goes to ``meta``. ``imu``: ``"raw"``
    restores the sensor's output by adding back the onboard bias estimates (when the file has
    them; ``meta["imu_biases_restored"]``), ``"logged"`` keeps the values as stored.
    """
    import scipy.io

    p = check_file(path)
    mat = scipy.io.loadmat(io.BytesIO(check_mat5(p)), squeeze_me=True, struct_as_record=False)
    fd = mat.get("flight_data")
    if fd is None or not hasattr(fd, "_fieldnames"):
        names = ", ".join(k for k in mat if not k.startswith("__")) or "none"
        raise fail(p, f"no struct 'flight_data' (variables: {names})")
    have = set(fd._fieldnames)

    def field(name: str) -> np.ndarray:
        v = np.atleast_1d(np.asarray(getattr(fd, name), dtype=np.float64))
        if v.shape != t.shape:
            raise fail(p, f"flight_data.{name} has shape {v.shape}, flight_data.time has {t.shape}")
        return v

    missing = [k for k in ("time",) + _IMU_FIELDS if k not in have]
    if missing:
        raise fail(p, f"flight_data lacks required field(s) {', '.join(missing)}")
    if imu not in ("raw", "logged"):
        raise fail(p, f"imu={imu!r}: choose 'raw' or 'logged'")
    t = np.atleast_1d(np.asarray(fd.time, dtype=np.float64))
    if t.ndim != 1 or len(t) == 0:
        raise fail(p, f"flight_data.time is not a non-empty vector (shape {t.shape})")

    log = SensorLog(meta={
        "source": str(p), "format": "umn_thor", "vehicle": "flight", "gps_course_is_heading": False,
        "mag_unit": "uT", "mag_normalised": True, "mag_scale_ut": mag_field_ut,
        "declination_deg": declination_deg, "declination_source": "WMM2015 at the site, extrapolated to 2012",
        "flight_info": _info(mat),
    })
    # imuStatus 0 marks samples before the IMU delivered data (all zeros).
    imu_ok = field("imuStatus") != 0 if "imuStatus" in have else np.ones(len(t), bool)
    data = np.column_stack([field(k) for k in _IMU_FIELDS])
    restore = imu == "raw" and set(_BIAS_FIELDS) <= have
    if restore:
        data += np.column_stack([field(k) for k in _BIAS_FIELDS])
    log.meta["imu_biases_restored"] = restore
    add_stream(log, "imu", t[imu_ok], data[imu_ok], p,
               "flight_data p q r ax ay az" + (" + *_bias" if restore else ""))
    if {"hx", "hy", "hz"} <= have:
        mag = np.column_stack([field(k) for k in ("hx", "hy", "hz")])[imu_ok] * (mag_field_ut * MAG_AXES)
        add_stream(log, "mag", t[imu_ok], mag, p, "flight_data hx hy hz")
        log.meta["mag_calibrated"] = False

    if set(_GPS_FIELDS) <= have:
        tow = field("GPS_TOW")
        new = changed_rows(tow) & (tow > 0)  # TOW 0: no fix yet
        gps = np.column_stack([field(k) for k in _GPS_FIELDS[:6]])[new]
        add_stream(log, "gps", t[new], gps, p, "flight_data lat lon alt vn ve vd at GPS_TOW changes")
        span = airborne_span(t[new], np.hypot(gps[:, 3], gps[:, 4]), airborne_speed_mps)
        log.meta["airborne_span_s"] = list(span) if span else None
    else:
        log.meta["airborne_span_s"] = None

    if {"phi", "theta", "psi"} <= have:
        invalid = field("navValid") != 0 if "navValid" in have else np.zeros(len(t), bool)
        if invalid.all():
            raise fail(p, "flight_data.navValid never flags a valid navigation solution")
        first = int(np.argmin(invalid))
        q = euler_to_quat(field("phi"), field("theta"), field("psi"))
        add_stream(log, "ref", t[first:], q[first:], p, "flight_data phi theta psi")
        # Edges alternate: start of an invalid span, start of the next valid one (or the end).
        edges = list(np.flatnonzero(np.diff(invalid[first:].astype(int))) + first + 1)
        if len(edges) % 2:
            edges.append(len(t))
        log.meta["ref_coasting_spans_s"] = [
            [float(t[a]), float(t[b - 1])] for a, b in zip(edges[::2], edges[1::2], strict=True)
        ]
        log.meta["reference"] = "onboard"
        log.meta["reference_note"] = "the aircraft's own 15-state GPS/INS filter, not an independent INS"

    if airborne_only:
        span = log.meta["airborne_span_s"]
        if span is None:
            raise fail(p, f"airborne_only: no GPS fix faster than {airborne_speed_mps} m/s, no airborne part")
        for kind, s in list(log.streams.items()):
            k = (s.t >= span[0]) & (s.t <= span[1])
            log.streams[kind] = type(s)(kind, s.t[k], s.data[k])
    return log
