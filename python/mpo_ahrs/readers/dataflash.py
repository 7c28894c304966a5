"""ArduPilot DataFlash ``.bin`` reader (pymavlink's DFReader), for the layouts of every firmware
generation pymavlink reads.

ArduPilot logs in the project's frames already: body FRD, NED, accelerometer specific force
(about (0, 0, −9.8) m/s^2 level at rest). pymavlink applies the format's scale factors
(centidegrees -> degrees, 1e-7 degree integers -> degrees, centimetres -> metres). Conversions
here: the boot clock -> s; ``MAG`` milligauss -> µT; GPS speed and course over ground ->
``vel_n``, ``vel_e``, with ``VZ`` (down positive) as ``vel_d``; the onboard ``ATT`` Euler angles
(degrees, Z-Y-X) -> body-to-NED quaternion. ``COMPASS_DEC`` (radians) gives
``meta["declination_deg"]``.

Generations: until 2015 (ArduCopter 3.2, Plane 3.2) messages are stamped ``TimeMS`` (ms since
boot), except GPS, whose ``TimeMS`` is the receiver's time of week and ``T`` the boot time; since,
``TimeUS`` (µs since boot) and the GPS time of week ``GMS``. Several IMUs, magnetometers or GPS
are told apart by the instance field ``I`` (since 2021, ArduPilot 4.1) or by separate message
types (``IMU2``, ``MAG2``, ``GPS2``... before). A magnetometer sample of exactly (0, 0, 0) is no
measurement (no compass, or one that failed): such samples are not used and ``meta`` counts them.
"""

from __future__ import annotations

import contextlib
import io
from pathlib import Path

import numpy as np

from ..log import SensorLog
from ..rotations import euler_to_quat
from ._common import add_stream, changed_rows, check_file, course_velocity, fail, guarded

__all__ = ["read_dataflash", "DATAFLASH_MAGIC"]

DATAFLASH_MAGIC = b"\xa3\x95"
UT_PER_MILLIGAUSS = 0.1
_FIELDS = {
    "IMU": ("GyrX", "GyrY", "GyrZ", "AccX", "AccY", "AccZ"),
    "MAG": ("MagX", "MagY", "MagZ"),
    "GPS": ("Status", "GMS", "Lat", "Lng", "Alt", "Spd", "GCrs", "VZ"),
    "ATT": ("Roll", "Pitch", "Yaw"),
}
#: Message types of the instances before the ``I`` field: type -> (kind, instance).
_TYPES = {"IMU": ("IMU", None), "IMU2": ("IMU", 1), "IMU3": ("IMU", 2), "MAG": ("MAG", None),
          "MAG2": ("MAG", 1), "MAG3": ("MAG", 2), "GPS": ("GPS", None), "GPS2": ("GPS", 1),
          "ATT": ("ATT", None)}
_PARAMS = ("COMPASS_DEC", "COMPASS_AUTODEC", "COMPASS_USE", "COMPASS_ORIENT", "AHRS_EKF_TYPE",
           "AHRS_ORIENTATION", "EK2_MAG_CAL", "EK3_MAG_CAL", "EK3_SRC1_YAW", "GPS_TYPE")
_VEHICLES = {"ArduCopter": "multicopter", "ArduPlane": "flight", "ArduRover": "car", "Rover": "car",
             "Blimp": "flight", "ArduSub": "unknown", "AntennaTracker": "unknown"}


@guarded("ArduPilot DataFlash")
def read_dataflash(
    path: str | Path,
    *,
    instances: dict[str, int] | None = None,
    reference: str = "auto",
    min_fix_type: int = 3,
    salvage: bool = False,
) -> SensorLog:
    """Read an ArduPilot DataFlash log. ``instances``: message type -> instance ``I`` to use
    (``{"IMU": 1}``); by default the only one, else instance 0, which ArduPilot makes primary.
    ``reference``: ``"auto"``/``"onboard"`` (the ``ATT`` message) or ``"none"``.
    ``min_fix_type``: least GPS ``Status`` kept (3: 3D fix). ``salvage``: read what pymavlink
    recovers from a truncated or corrupted file (it skips damaged bytes) instead of raising."""
    from pymavlink import DFReader

    p = check_file(path)
    with open(p, "rb") as f:
        if f.read(2) != DATAFLASH_MAGIC:
            raise fail(p, "not an ArduPilot DataFlash log (bad magic bytes)")
    if reference not in ("auto", "onboard", "none"):
        raise fail(p, f"reference must be 'auto', 'onboard' or 'none', not {reference!r}")
    rows: dict[str, dict[int, list[tuple]]] = {k: {} for k in _FIELDS}
    seen: set[str] = set()
    layouts: dict[str, tuple[str, int | None, str, float, tuple[str, ...]]] = {}
    firmware = ""
    # pymavlink reports the damaged bytes it skips on stderr only: capture them.
    notes = io.StringIO()
    with contextlib.redirect_stderr(notes):
        df = DFReader.DFReader_binary(str(p), zero_time_base=False)
        while (m := df.recv_match(type=list(_TYPES) + ["MSG"])) is not None:
            name = m.get_type()
            seen.add(name)
            if name == "MSG":
                text = str(m.Message)
                if not firmware and text.startswith(tuple(_VEHICLES)):
                    firmware = text
                continue
            if name not in layouts:
                layouts[name] = _layout(p, name, m.get_fieldnames())
            kind, inst, clock, scale, fields = layouts[name]
            if inst is None:
                inst = int(getattr(m, "I", 0) or 0)
            rows[kind].setdefault(inst, []).append((getattr(m, clock) * scale,) + tuple(getattr(m, c) for c in fields))
    problems = []
    if "Skipped" in notes.getvalue() or "Failed to parse" in notes.getvalue():
        problems.append("corrupted: pymavlink skipped damaged bytes")
    if df.data_len - df.offset > 0:
        problems.append(f"truncated: the last {df.data_len - df.offset} bytes are not a whole message")
    if problems and not salvage:
        raise fail(p, "; ".join(problems) + "; pass salvage=True to read the rest")
    vehicle = next((v for k, v in _VEHICLES.items() if firmware.startswith(k)), "unknown")
    params = {k: float(df.params[k]) for k in _PARAMS if k in df.params}
    log = SensorLog(meta={"source": str(p), "format": "ardupilot_dataflash", "vehicle": vehicle,
                          "gps_course_is_heading": vehicle == "car", "firmware": firmware,
                          "onboard_params": params, "mag_unit": "uT", "instances": {}})
    if problems:
        log.meta["salvaged"] = "; ".join(problems)
    if "COMPASS_DEC" in params:
        log.meta["declination_deg"] = float(np.degrees(params["COMPASS_DEC"]))
        log.meta["declination_source"] = "COMPASS_DEC" + (
            " (COMPASS_AUTODEC: set from the GPS position in flight)" if params.get("COMPASS_AUTODEC") else "")

    def pick(kind: str) -> np.ndarray | None:
        by_inst = rows[kind]
        if not by_inst:
            return None
        want = (instances or {}).get(kind)
        if want is None:
            want = next(iter(by_inst)) if len(by_inst) == 1 else 0
        if want not in by_inst:
            raise fail(p, f"{kind} has no instance {want}; it has {sorted(by_inst)}; choose with "
                          f"instances={{{kind!r}: N}}")
        log.meta["instances"][kind] = want
        return np.array(by_inst[want], dtype=np.float64)

    imu = pick("IMU")
    if imu is None:
        raise fail(p, f"no IMU messages; the log has {', '.join(sorted(seen)) or 'none of IMU, MAG, GPS, ATT, MSG'}")
    add_stream(log, "imu", imu[:, 0], imu[:, 1:], p, "IMU")
    mag = pick("MAG")
    if mag is not None:
        zero = np.all(mag[:, 1:] == 0.0, axis=1)
        if zero.any():
            log.meta["mag_zero_samples"] = int(zero.sum())
            log.meta["mag_unused"] = (f"{int(zero.sum())} of {len(mag)} MAG samples are (0, 0, 0), no "
                                      f"measurement (no compass or a failed one): not used")
        if not zero.all():
            add_stream(log, "mag", mag[~zero, 0], mag[~zero, 1:] * UT_PER_MILLIGAUSS, p, "MAG")
    gps = pick("GPS")
    if gps is not None:
        # A fix is new when the receiver's time of week (GMS, ms) changes.
        ok = (gps[:, 1] >= min_fix_type) & changed_rows(gps[:, 2])
        if ok.any():
            g = gps[ok]
            data = np.column_stack([g[:, 3:6], course_velocity(g[:, 6], np.radians(g[:, 7]), g[:, 8])])
            add_stream(log, "gps", g[:, 0], data, p, "GPS")
    att = pick("ATT") if reference != "none" else None
    if att is not None:
        roll, pitch, yaw = np.radians(att[:, 1:4]).T
        add_stream(log, "ref", att[:, 0], euler_to_quat(roll, pitch, yaw), p, "ATT")
        log.meta["reference"] = "onboard"
    return log


def _layout(p: Path, name: str, fields: list[str]) -> tuple[str, int | None, str, float, tuple[str, ...]]:
    """How to read a message type of this log: its kind, instance (``None``: from the ``I``
    field), boot-clock field and its unit in s, and the data fields in ``_FIELDS`` order."""
    kind, inst = _TYPES[name]
    if kind == "GPS" and "TimeUS" not in fields:
        clock, scale, renamed = "T", 1e-3, {"GMS": "TimeMS"}  # TimeMS: the receiver's time of week
    elif "TimeUS" in fields:
        clock, scale, renamed = "TimeUS", 1e-6, {}
    else:
        clock, scale, renamed = "TimeMS", 1e-3, {}
    wanted = (clock,) + tuple(renamed.get(c, c) for c in _FIELDS[kind])
    missing = [c for c in wanted if c not in fields]
    if missing:
        raise fail(p, f"{name} messages lack the field(s) {', '.join(missing)} (they have "
                      f"{', '.join(fields)}): a layout this reader does not know")
    return kind, inst, clock, scale, wanted[1:]
