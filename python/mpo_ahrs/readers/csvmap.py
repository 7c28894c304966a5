"""Any delimited text log, through a small mapping file (TOML or JSON) naming columns and units.

Example mapping (TOML; JSON with the same structure works too)::

    delimiter = ","          # optional, default ","
    time = "t_ms"            # the time column
    time_unit = "ms"         # s, ms, us, ns
    axes = "FLU"             # directions of the sensor's x, y, z (F/B, R/L, D/U); default "FRD"

    [imu]
    gyro = ["gx", "gy", "gz"]
    gyro_unit = "deg/s"      # rad/s, deg/s
    accel = ["ax", "ay", "az"]
    accel_unit = "g"         # m/s^2, g
    accel_negate = false     # true if the sensor reports −(specific force), i.e. +g downwards

    [mag]                    # optional
    columns = ["mx", "my", "mz"]
    unit = "gauss"           # uT, nT, mT, gauss
    held = true              # value repeated between samples: keep only rows where it changes

    [gps]                    # optional: lat, lon, alt, vel_n, vel_e, vel_d
    columns = ["lat", "lon", "alt", "vn", "ve", "vd"]
    latlon_unit = "deg"      # deg, 1e-7deg
    held = true

    [ref]                    # optional: quaternion [w, x, y, z] or euler [roll, pitch, yaw]
    quaternion = ["qw", "qx", "qy", "qz"]
    frame = "NED"            # the earth frame: NED or ENU; the body is the sensor frame above

A stream's sample exists on the rows where its columns are all filled (empty cells mean no
sample: multi-rate logs); a row with only some of them filled is an error. Sensor-frame data
become FRD body data with ``remap_axes(log, axes)``; a sensor-to-earth reference quaternion
becomes body-to-NED as ``q_b^n = q(NED<-earth) ⊗ q_s^earth ⊗ q(C_b^s)``.
"""

from __future__ import annotations

import json
import tomllib
from pathlib import Path
from typing import Any

import numpy as np

from ..log import SensorLog
from ..rotations import enu_to_ned_quat, euler_to_quat, quat_normalize
from ._common import G0, UT_PER_GAUSS, add_stream, axis_map, changed_rows, check_file, fail, guarded, remap_axes

__all__ = ["read_mapped_csv", "mapping_for"]

_TIME = {"s": 1.0, "ms": 1e-3, "us": 1e-6, "ns": 1e-9}
_GYRO = {"rad/s": 1.0, "deg/s": np.pi / 180}
_ACCEL = {"m/s^2": 1.0, "g": G0}
_MAG = {"uT": 1.0, "nT": 1e-3, "mT": 1e3, "gauss": UT_PER_GAUSS}
_LATLON = {"deg": 1.0, "1e-7deg": 1e-7}
_ANGLE = {"rad": 1.0, "deg": np.pi / 180}
_SUFFIXES = (".mapping.toml", ".mapping.json")


def mapping_for(path: str | Path) -> Path | None:
    """The mapping file beside a CSV (``data.csv`` -> ``data.mapping.toml`` or ``.json``), if any."""
    p = Path(path)
    for suffix in _SUFFIXES:
        m = p.with_name(p.stem + suffix)
        if m.is_file():
            return m
    return None


def _load_mapping(mapping: str | Path | dict[str, Any]) -> tuple[dict[str, Any], str]:
    if isinstance(mapping, dict):
        return mapping, "<mapping>"
    m = Path(mapping)
    text = m.read_text()
    try:
        return (json.loads(text) if m.suffix == ".json" else tomllib.loads(text)), str(m)
    except (ValueError, tomllib.TOMLDecodeError) as e:
        raise fail(m, f"bad mapping file: {e}") from None


def _unit(table: dict[str, float], spec: dict[str, Any], key: str, default: str, where: str) -> float:
    name = spec.get(key, default)
    if name not in table:
        raise fail(where, f"{key} = {name!r}: one of {', '.join(table)} expected")
    return table[name]


@guarded("mapped CSV")
def read_mapped_csv(path: str | Path, *, mapping: str | Path | dict[str, Any] | None = None) -> SensorLog:
    """Read a delimited text log as the ``mapping`` (file or dict; default: the mapping file
    beside the CSV, see ``mapping_for``) describes; see the module doc for the mapping's keys."""
    p = check_file(path)
    if mapping is None:
        mapping = mapping_for(p)
        if mapping is None:
            raise fail(p, f"no mapping given and no {' or '.join(p.stem + s for s in _SUFFIXES)} beside it")
    spec, where = _load_mapping(mapping)
    delim = spec.get("delimiter", ",")
    with open(p, encoding="utf-8-sig") as f:
        header = [h.strip() for h in f.readline().rstrip("\r\n").split(delim)]

    def cols(names: Any, n: int, what: str) -> list[int]:
        if not isinstance(names, list) or len(names) != n:
            raise fail(where, f"{what}: a list of {n} column names expected, got {names!r}")
        missing = [c for c in names if c not in header]
        if missing:
            raise fail(p, f"line 1: no column {', '.join(map(repr, missing))} (mapping {what}); "
                          f"columns: {', '.join(header)}")
        return [header.index(c) for c in names]

    if "time" not in spec or "imu" not in spec:
        raise fail(where, "the mapping needs 'time' and an [imu] table")
    imu = spec["imu"]
    plan: dict[str, list[int]] = {"time": cols([spec["time"]], 1, "time"),
                                  "imu": cols(imu.get("gyro"), 3, "imu.gyro") + cols(imu.get("accel"), 3, "imu.accel")}
    for kind, n in (("mag", 3), ("gps", 6)):
        if kind in spec:
            plan[kind] = cols(spec[kind].get("columns"), n, f"{kind}.columns")
    if "ref" in spec:
        r = spec["ref"]
        if "quaternion" in r:
            plan["ref"] = cols(r["quaternion"], 4, "ref.quaternion")
        else:
            plan["ref"] = cols(r.get("euler"), 3, "ref.euler")
    used = sorted({c for v in plan.values() for c in v})
    data = np.genfromtxt(p, delimiter=delim, skip_header=1, usecols=used, filling_values=np.nan,
                         invalid_raise=True, ndmin=2, encoding="utf-8")
    if data.size == 0:
        raise fail(p, "no data rows after the header")
    col = {c: data[:, i] for i, c in enumerate(used)}
    t = col[plan["time"][0]] * _unit(_TIME, spec, "time_unit", "s", where)
    axes = spec.get("axes", "FRD")
    axis_map(axes)  # an invalid code fails before the data are converted
    log = SensorLog(meta={"source": str(p), "format": "csv_mapped", "mapping": where,
                          "vehicle": spec.get("vehicle", "unknown"),
                          "gps_course_is_heading": bool(spec.get("gps_course_is_heading", False)),
                          "mag_unit": "uT"})
    if "declination_deg" in spec:
        log.meta["declination_deg"] = float(spec["declination_deg"])

    def rows(kind: str, held: bool = False) -> tuple[np.ndarray, np.ndarray]:
        block = np.column_stack([col[c] for c in plan[kind]])
        filled = np.isfinite(block)
        partial = filled.any(axis=1) & ~filled.all(axis=1)
        if partial.any():
            i = int(np.flatnonzero(partial)[0])
            raise fail(p, f"line {i + 2}: stream {kind!r} has some of its columns empty")
        ok = filled.all(axis=1)
        if held:
            ok &= changed_rows(np.where(filled, block, 0.0))
        return t[ok], block[ok]

    ti, b = rows("imu")
    gyro = b[:, :3] * _unit(_GYRO, imu, "gyro_unit", "rad/s", where)
    acc = b[:, 3:] * _unit(_ACCEL, imu, "accel_unit", "m/s^2", where) * (-1.0 if imu.get("accel_negate") else 1.0)
    add_stream(log, "imu", ti, np.hstack([gyro, acc]), p, "mapped imu columns")
    if "mag" in plan:
        tm, b = rows("mag", spec["mag"].get("held", False))
        add_stream(log, "mag", tm, b * _unit(_MAG, spec["mag"], "unit", "uT", where), p, "mapped mag columns")
    if "gps" in plan:
        tg, b = rows("gps", spec["gps"].get("held", False))
        b[:, :2] *= _unit(_LATLON, spec["gps"], "latlon_unit", "deg", where)
        add_stream(log, "gps", tg, b, p, "mapped gps columns")
    if "ref" in plan:
        r = spec["ref"]
        tr, b = rows("ref")
        if "quaternion" in r:
            q = quat_normalize(b)
        else:
            roll, pitch, yaw = (b * _unit(_ANGLE, r, "unit", "rad", where)).T
            q = euler_to_quat(roll, pitch, yaw)
        frame = r.get("frame", "NED")
        if frame not in ("NED", "ENU"):
            raise fail(where, f"ref.frame = {frame!r}: NED or ENU expected")
        add_stream(log, "ref", tr, enu_to_ned_quat(q) if frame == "ENU" else q, p, "mapped ref columns")
    # Built in the sensor frame, then re-expressed in FRD.
    return remap_axes(log, axes)
