"""x-io Technologies sensor CSV reader (the layout of the x-io Fusion examples).

Columns: ``Time (s)``, gyroscope X/Y/Z (deg/s), accelerometer X/Y/Z (g), magnetometer X/Y/Z (µT).
The accelerometer reads about +1 g on z when the device lies flat: z points up, x forward, y
left (FLU). Like every accelerometer it measures specific force, so only the frame changes: the
body frame is taken as the FRD frame obtained by rotating the sensor frame 180° about x,
``(x, y, z)_FRD = (x, −y, −z)_FLU``, applied to all three sensors; at rest level the converted
accelerometer reads (0, 0, −g). Conversions: deg/s -> rad/s, g -> m/s^2 (standard gravity).
The magnetometer updates slower than the file's rows and its value is held in between: only rows
where it changes become magnetometer samples.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..log import G0, SensorLog
from ._common import add_stream, changed_rows, check_file, fail, guarded, remap_axes

__all__ = ["read_xio_csv", "XIO_HEADER"]

XIO_HEADER = "Time (s),Gyroscope X (deg/s)"
_COLUMNS = (
    "Time (s)",
    "Gyroscope X (deg/s)", "Gyroscope Y (deg/s)", "Gyroscope Z (deg/s)",
    "Accelerometer X (g)", "Accelerometer Y (g)", "Accelerometer Z (g)",
    "Magnetometer X (uT)", "Magnetometer Y (uT)", "Magnetometer Z (uT)",
)


@guarded("x-io CSV")
def read_xio_csv(path: str | Path, *, hold_mag: bool = True, salvage: bool = False) -> SensorLog:
    """Read an x-io sensor CSV (times in s as in the file). ``hold_mag=False`` keeps a
    magnetometer sample on every row instead of only where its value changes.

    The exporter ends every row with a line break, so a last row without one was cut mid-way
    (its last number may be incomplete): a ``LogError``, or with ``salvage=True`` that row is
    dropped."""
    p = check_file(path)
    with open(p, encoding="utf-8-sig", errors="strict") as f:
        header = [h.strip() for h in f.readline().rstrip("\r\n").split(",")]
        if header[: len(_COLUMNS)] != list(_COLUMNS):
            raise fail(p, f"line 1: not the x-io header; expected {', '.join(_COLUMNS)}")
        text = f.read()
    if text and not text.endswith("\n"):
        if not salvage:
            raise fail(p, "truncated: the last row has no line break (cut mid-row); "
                          "pass salvage=True to drop it")
        text = text[: text.rfind("\n") + 1]
    if not text.strip():
        raise fail(p, "no data rows after the header")
    try:
        rows = np.loadtxt(text.splitlines(), delimiter=",", ndmin=2, usecols=range(len(_COLUMNS)))
    except ValueError as e:
        # numpy names the offending line counting from the first data line.
        raise fail(p, f"bad data row (line numbers after the header): {e}") from None
    t = rows[:, 0]
    gyro, acc, mag = np.deg2rad(rows[:, 1:4]), rows[:, 4:7] * G0, rows[:, 7:10]
    log = SensorLog(meta={"source": str(p), "format": "xio_csv", "vehicle": "unknown",
                          "gps_course_is_heading": False, "mag_unit": "uT"})
    add_stream(log, "imu", t, np.hstack([gyro, acc]), p, "gyroscope and accelerometer columns")
    new = changed_rows(mag) if hold_mag else np.ones(len(t), bool)
    add_stream(log, "mag", t[new], mag[new], p, "magnetometer columns")
    return remap_axes(log, "FLU")  # (x, y, z)_FRD = (x, −y, −z)_FLU
