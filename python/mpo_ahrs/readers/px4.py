"""PX4 ULog reader (pyulog), both topic layouts.

PX4 already uses the project's frames: body FRD, navigation NED, ``vehicle_attitude.q`` Hamilton,
scalar first, body-to-NED; the accelerometer reports specific force (about (0, 0, −9.8) m/s^2 at
rest level). Conversions done here: timestamps µs -> s (PX4's boot-time clock, common to all
topics, kept as logged), magnetometer gauss -> µT, GPS latitude/longitude 1e-7 deg integers ->
deg and altitude mm -> m (older messages; newer ones carry float degrees and metres).

Topics, in order of preference:

* IMU: ``sensor_combined`` (the estimator's input; accelerometer interpolated onto the gyroscope
  timestamps when the log gives it a relative time offset), else ``sensor_gyro`` +
  ``sensor_accel`` (accelerometer interpolated onto the gyroscope timestamps);
* magnetometer: inside ``sensor_combined`` (older logs: its value is held between magnetometer
  samples, so only new magnetometer timestamps are kept), else ``vehicle_magnetometer``
  (calibrated, body frame), else ``sensor_mag`` (raw, sensor frame: noted in ``meta``);
* GPS: ``vehicle_gps_position``, else ``sensor_gps``, fixes with ``fix_type >= min_fix_type``;
* reference: ``vehicle_attitude_groundtruth`` (simulation) or ``vehicle_attitude`` (onboard).
"""

from __future__ import annotations

import io
import struct
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from ..log import SensorLog
from ..rotations import quat_normalize
from ._common import UT_PER_GAUSS, add_stream, changed_rows, check_file, fail, guarded

__all__ = ["read_ulog", "ULOG_MAGIC"]

ULOG_MAGIC = b"ULog\x01\x12\x35"
_HEADER_SIZE = 16
# PX4's marker for "no sample" in *_timestamp_relative fields.
_RELATIVE_TIMESTAMP_INVALID = 2**31 - 1

# MAV_TYPE values: fixed wing, quadrotor, coaxial, helicopter, airship, free balloon, hexa-,
# octo-, tricopter, flapping wing, kite, VTOL types, parafoil, dodeca-, decarotor.
#: MAVLink MAV_TYPE: rotorcraft that hover and turn on the spot (quad-, coaxial, heli, hexa-, octo-,
#: tri-, dodeca-, decarotor), the other aircraft (fixed wing, airship, VTOL, ...).
_MULTICOPTER_MAV_TYPES = {2, 3, 4, 13, 14, 15, 29, 35}
_AIR_MAV_TYPES = {1, 7, 8, 16, 17, 19, 20, 21, 22, 23, 24, 25, 28}
_GROUND_MAV_TYPES = {10}  # ground rover: no side slip, its GPS course is its heading

# Parameters of PX4's attitude estimators that bear on heading and on how this log was made.
_PARAM_PREFIXES = (
    "EKF2_MAG_", "EKF2_DECL_TYPE", "EKF2_HDG_GATE", "EKF2_GPS_CTRL", "EKF2_AID_MASK",
    "ATT_MAG_DECL", "ATT_W_", "SYS_MC_EST_GROUP", "MAV_TYPE", "SENS_BOARD_", "CAL_MAG0_ROT",
)


def _check_complete(raw: bytes, path: Path) -> tuple[bool, str]:
    """Walk the ULog message headers; return (whether the file ends on a message boundary, why)."""
    pos, n = _HEADER_SIZE, len(raw)
    unpack = struct.Struct("<HB").unpack_from
    while pos + 3 <= n:
        size, _ = unpack(raw, pos)
        if pos + 3 + size > n:
            return False, (
                f"truncated: the message at byte {pos} needs {size} bytes but the file ends "
                f"after {n - pos - 3}"
            )
        pos += 3 + size
    if pos != n:
        return False, f"truncated: {n - pos} stray bytes at the end (a cut message header)"
    return True, ""


def _fields(ds, prefix: str, n: int = 3) -> np.ndarray:
    return np.column_stack([ds.data[f"{prefix}[{i}]"] for i in range(n)]).astype(np.float64)


def _times(ds) -> np.ndarray:
    """Sample times in µs: ``timestamp_sample`` (the measurement time) where the topic fills it,
    else ``timestamp`` (publication time). Simulated topics leave ``timestamp_sample`` at 0."""
    ts = ds.data.get("timestamp_sample")
    if ts is not None and len(ts) and np.all(ts > 0) and np.all(np.diff(ts.astype(np.int64)) > 0):
        return ts.astype(np.int64)
    return ds.data["timestamp"].astype(np.int64)


class _Topics:
    """The log's datasets by name and instance, with the instance-choice rule."""

    def __init__(self, ulog, path: Path, instances: Mapping[str, int]):
        self.path = path
        self.by_name: dict[str, dict[int, Any]] = {}
        for d in ulog.data_list:
            self.by_name.setdefault(d.name, {})[d.multi_id] = d
        self.instances = dict(instances)
        self.used: dict[str, str] = {}
        sel = self.by_name.get("sensor_selection", {}).get(0)
        # The sensor PX4 itself selected, by device id (topics that carry device_id).
        self.selected_ids: dict[str, int] = {}
        if sel is not None and len(sel.data["timestamp"]):
            for topic, field in (("sensor_gyro", "gyro_device_id"), ("sensor_accel", "accel_device_id")):
                if field in sel.data:
                    self.selected_ids[topic] = int(sel.data[field][-1])

    def __contains__(self, name: str) -> bool:
        return name in self.by_name

    def get(self, name: str):
        """The dataset of topic ``name``: the requested instance, the only one, the one PX4
        selected, or the one with clearly the most samples; otherwise a LogError with the choices."""
        inst = self.by_name[name]
        if name in self.instances:
            k = self.instances[name]
            if k not in inst:
                raise fail(self.path, f"topic {name!r} has no instance {k}; it has {sorted(inst)}")
        elif len(inst) == 1:
            k = next(iter(inst))
        else:
            k = self._auto(name, inst)
        self.used[name] = f"{name}[{k}]" if len(inst) > 1 else name
        return inst[k]

    def _auto(self, name: str, inst: dict[int, Any]) -> int:
        sel = self.selected_ids.get(name)
        if sel is not None:
            hits = [k for k, d in inst.items() if "device_id" in d.data and sel in d.data["device_id"]]
            if len(hits) == 1:
                return hits[0]
        counts = {k: len(d.data["timestamp"]) for k, d in inst.items()}
        best = max(counts.values())
        top = [k for k, c in counts.items() if c == best]
        if len(top) == 1:
            return top[0]
        choices = ", ".join(
            f"{k} ({counts[k]} samples"
            + (f", device_id {int(inst[k].data['device_id'][0])})" if "device_id" in inst[k].data else ")")
            for k in sorted(inst)
        )
        raise fail(
            self.path,
            f"topic {name!r} has several instances and none is clearly the one to use: {choices}; "
            f"choose with instances={{{name!r}: N}}",
        )


def _read_imu(topics: _Topics, log: SensorLog, path: Path) -> None:
    if "sensor_combined" in topics:
        ds = topics.get("sensor_combined")
        gyro_key = "gyro_rad" if "gyro_rad[0]" in ds.data else "gyro_rad_s"
        t = ds.data["timestamp"].astype(np.int64)
        gyro = _fields(ds, gyro_key)
        acc = _fields(ds, "accelerometer_m_s2")
        rel = ds.data.get("accelerometer_timestamp_relative")
        if rel is not None and np.any(rel != 0):
            ok = rel != _RELATIVE_TIMESTAMP_INVALID
            acc = _interp_rows(t, t[ok] + rel[ok].astype(np.int64), acc[ok], path)
        _add_imu(log, t, gyro, acc, path, topics.used["sensor_combined"])
        return
    if "sensor_gyro" in topics and "sensor_accel" in topics:
        g, a = topics.get("sensor_gyro"), topics.get("sensor_accel")
        tg, ta = _times(g), _times(a)
        keep = (tg >= ta[0]) & (tg <= ta[-1])  # interpolate, never extrapolate
        if not keep.any():
            raise fail(path, "sensor_gyro and sensor_accel do not overlap in time")
        gyro = np.column_stack([g.data[c] for c in "xyz"]).astype(np.float64)[keep]
        acc = _interp_rows(tg[keep], ta, np.column_stack([a.data[c] for c in "xyz"]).astype(np.float64), path)
        _add_imu(log, tg[keep], gyro, acc, path, f"{topics.used['sensor_gyro']} + {topics.used['sensor_accel']}")
        return
    have = ", ".join(sorted(topics.by_name)) or "no topics"
    raise fail(path, f"no IMU data: needs topic sensor_combined, or sensor_gyro and sensor_accel; the log has {have}")


def _interp_rows(t_new: np.ndarray, t: np.ndarray, rows: np.ndarray, path: Path) -> np.ndarray:
    """Accelerometer rows sampled at ``t`` interpolated linearly onto the gyroscope times."""
    if len(t) < 2 or np.any(np.diff(t) <= 0):
        raise fail(path, "accelerometer timestamps do not increase: cannot align them with the gyroscope")
    return np.column_stack([np.interp(t_new, t, rows[:, j]) for j in range(rows.shape[1])])


def _add_imu(log: SensorLog, t_us: np.ndarray, gyro: np.ndarray, acc: np.ndarray, path: Path, src: str) -> None:
    add_stream(log, "imu", t_us * 1e-6, np.hstack([gyro, acc]), path, src)
    log.meta["topics"]["imu"] = src


def _read_mag(topics: _Topics, log: SensorLog, path: Path) -> None:
    sc = topics.by_name.get("sensor_combined", {})
    ds = next(iter(sc.values()), None) if len(sc) == 1 else None
    if ds is not None and "magnetometer_ga[0]" in ds.data:
        rel = ds.data["magnetometer_timestamp_relative"]
        ok = rel != _RELATIVE_TIMESTAMP_INVALID
        t = ds.data["timestamp"].astype(np.int64)[ok] + rel[ok].astype(np.int64)
        mag = _fields(ds, "magnetometer_ga")[ok]
        new = changed_rows(t)  # held between magnetometer samples: keep each sample once
        src, t, mag = "sensor_combined.magnetometer_ga", t[new], mag[new]
    elif "vehicle_magnetometer" in topics:
        ds = topics.get("vehicle_magnetometer")
        t, mag, src = _times(ds), _fields(ds, "magnetometer_ga"), topics.used["vehicle_magnetometer"]
    elif "sensor_mag" in topics:
        ds = topics.get("sensor_mag")
        t = _times(ds)
        mag = np.column_stack([ds.data[c] for c in "xyz"]).astype(np.float64)
        src = topics.used["sensor_mag"] + " (raw: sensor frame, uncalibrated)"
    else:
        return
    add_stream(log, "mag", t * 1e-6, mag * UT_PER_GAUSS, path, src)
    log.meta["topics"]["mag"] = src


def _read_gps(topics: _Topics, log: SensorLog, path: Path, min_fix_type: int) -> None:
    name = next((n for n in ("vehicle_gps_position", "sensor_gps") if n in topics), None)
    if name is None:
        return
    ds = topics.get(name)
    d = ds.data
    if "latitude_deg" in d:  # PX4 >= 1.14: float64 degrees and metres
        lat, lon, alt = d["latitude_deg"], d["longitude_deg"], d["altitude_msl_m"]
    else:  # int32 1e-7 degrees, int32 millimetres
        lat, lon, alt = d["lat"] * 1e-7, d["lon"] * 1e-7, d["alt"] * 1e-3
    vel = np.column_stack([d["vel_n_m_s"], d["vel_e_m_s"], d["vel_d_m_s"]])
    ok = d["fix_type"] >= min_fix_type
    if "vel_ned_valid" in d:
        ok &= d["vel_ned_valid"].astype(bool)
    if "time_utc_usec" in d:
        # The receiver's own fix time: a republished, unchanged fix is not a new measurement.
        ok &= changed_rows(d["time_utc_usec"])
    if not ok.any():
        log.meta["gps_note"] = f"{name}: no fix with fix_type >= {min_fix_type}"
        return
    data = np.column_stack([lat, lon, alt, vel]).astype(np.float64)[ok]
    add_stream(log, "gps", _times(ds)[ok] * 1e-6, data, path, topics.used[name])
    log.meta["topics"]["gps"] = topics.used[name]


def _read_reference(topics: _Topics, log: SensorLog, path: Path, reference: str) -> None:
    choices = {"groundtruth": "vehicle_attitude_groundtruth", "onboard": "vehicle_attitude"}
    if reference == "none":
        return
    if reference == "auto":
        name = next((choices[k] for k in ("groundtruth", "onboard") if choices[k] in topics), None)
        if name is None:
            return
    elif reference in choices:
        name = choices[reference]
        if name not in topics:
            raise fail(path, f"reference={reference!r} needs topic {name!r}, which the log lacks")
    else:
        raise fail(path, f"reference must be 'auto', 'onboard', 'groundtruth' or 'none', not {reference!r}")
    ds = topics.get(name)
    q = _fields(ds, "q", 4)
    # Before initialisation an estimator may publish a zero quaternion: not an attitude.
    ok = np.abs(np.linalg.norm(q, axis=1) - 1.0) < 1e-3
    if not ok.any():
        raise fail(path, f"topic {name!r} holds no unit quaternion")
    add_stream(log, "ref", _times(ds)[ok] * 1e-6, quat_normalize(q[ok]), path, topics.used[name])
    log.meta["topics"]["ref"] = topics.used[name]
    log.meta["reference"] = "groundtruth" if name == choices["groundtruth"] else "onboard"


def _vehicle_meta(params: Mapping[str, Any]) -> dict[str, Any]:
    mav = params.get("MAV_TYPE")
    if mav in _MULTICOPTER_MAV_TYPES:
        return {"vehicle": "multicopter", "gps_course_is_heading": False, "mav_type": int(mav)}
    if mav in _AIR_MAV_TYPES:
        return {"vehicle": "flight", "gps_course_is_heading": False, "mav_type": int(mav)}
    if mav in _GROUND_MAV_TYPES:
        return {"vehicle": "car", "gps_course_is_heading": True, "mav_type": int(mav)}
    return {"vehicle": "unknown", "gps_course_is_heading": False, "mav_type": mav}


def _declination_meta(params: Mapping[str, Any]) -> dict[str, Any]:
    """The declination PX4's estimator used, from its parameters (degrees east)."""
    group = params.get("SYS_MC_EST_GROUP")
    if "EKF2_MAG_DECL" in params and group in (None, 2):
        decl_type = int(params.get("EKF2_DECL_TYPE", 0))
        src = "EKF2_MAG_DECL"
        if decl_type & 1:
            # Bit 0: EKF2 looks the declination up from the GPS position (world magnetic model);
            # bit 1 saves that value to EKF2_MAG_DECL, so the parameter holds the site's value.
            src += " (EKF2_DECL_TYPE bit 0: looked up from GPS position" + (
                "; saved by bit 1)" if decl_type & 2 else "; parameter may be stale)")
        return {"estimator": "ekf2", "declination_deg": float(params["EKF2_MAG_DECL"]), "declination_source": src}
    if "ATT_MAG_DECL" in params:
        src = "ATT_MAG_DECL"
        if params.get("ATT_MAG_DECL_A"):
            src += " (ATT_MAG_DECL_A: replaced from GPS position when a fix exists)"
        return {"estimator": "attitude_estimator_q", "declination_deg": float(params["ATT_MAG_DECL"]),
                "declination_source": src}
    return {"estimator": "unknown"}


@guarded("PX4 ULog")
def read_ulog(
    path: str | Path,
    *,
    reference: str = "auto",
    instances: Mapping[str, int] | None = None,
    min_fix_type: int = 3,
    salvage: bool = False,
) -> SensorLog:
    """Read a PX4 ULog file into a ``SensorLog`` (times in s on the log's boot clock).

    ``reference``: ``"auto"`` (ground truth where the log has it, else the onboard estimate),
    ``"onboard"`` (``vehicle_attitude``), ``"groundtruth"`` (``vehicle_attitude_groundtruth``) or
    ``"none"``. ``instances``: topic name -> multi-instance id, for topics logged several times
    that the reader cannot choose between. ``min_fix_type``: the least GPS fix type kept (3: 3D).
    ``salvage``: read what survives of a truncated or corrupted file instead of raising.

    ``meta`` gets the vehicle kind, the estimator's declination (``declination_deg``) and
    heading-related parameters (``onboard_params``), and the topics used for each stream.
    """
    from pyulog import ULog  # an optional dependency: import only when a ULog is read

    p = check_file(path)
    raw = p.read_bytes()
    if raw[: len(ULOG_MAGIC)] != ULOG_MAGIC:
        raise fail(p, "not a ULog file (bad magic bytes)")
    if len(raw) < _HEADER_SIZE:
        raise fail(p, f"truncated: {len(raw)} bytes, shorter than the 16-byte ULog header")
    complete, why = _check_complete(raw, p)
    if not complete and not salvage:
        raise fail(p, why + "; pass salvage=True to read the complete messages before the cut")
    ulog = ULog(io.BytesIO(raw))
    if ulog.file_corruption and not salvage:
        raise fail(p, "corrupted: pyulog skipped damaged messages; pass salvage=True to read the rest")
    params = ulog.initial_parameters
    log = SensorLog(meta={"source": str(p), "format": "px4_ulog", "topics": {}})
    log.meta.update(_vehicle_meta(params))
    log.meta.update(_declination_meta(params))
    log.meta["onboard_params"] = {
        k: (float(v) if isinstance(v, float) else int(v))
        for k, v in sorted(params.items()) if k.startswith(_PARAM_PREFIXES)
    }
    log.meta["mag_unit"] = "uT"
    if not complete or ulog.file_corruption:
        log.meta["salvaged"] = why or "corrupted messages skipped"
    topics = _Topics(ulog, p, instances or {})
    _read_imu(topics, log, p)
    _read_mag(topics, log, p)
    _read_gps(topics, log, p, min_fix_type)
    _read_reference(topics, log, p, reference)
    return log
