"""Users' delimited text files, read through a mapping file (TOML or JSON) that names their columns,
units, clocks and the sensor's mounting. The keys are documented in docs/your-data.md; in short::

    time = "t_ms"                  # defaults for every stream: time column, unit, offset, file
    time_unit = "ms"               # s, ms, us, ns
    vehicle = "car"
    axes = "FLU"                   # or mount_matrix / mount_quaternion: sensor to body

    [imu]
    file = "imu.csv"               # relative to the mapping file
    gyro = ["gx", "gy", "gz"]
    gyro_unit = "deg/s"
    accel = ["ax", "ay", "az"]
    accel_unit = "g"

    [gps]
    file = "gps.csv"
    time = "unix_s"
    time_unit = "s"
    time_offset = -1700000000.0    # added to this stream's times, in seconds
    position = ["lat", "lon", "alt"]   # no velocity: derived from the positions

Each stream is read from its own file (or the default one); its samples are the rows where all of
its columns are filled. Times become seconds, ``time * unit + time_offset``, on the clock the
offsets define. Vectors are rotated from the sensor frame to the FRD body with the mount; the
reference attitude describes the sensor (rotated likewise) or the vehicle (``body = "vehicle"``).
"""

from __future__ import annotations

import json
import tomllib
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from ..io._shared import MAPPING_SUFFIXES, mapping_for
from ..log import UNITS, VEHICLES, LogError, SensorLog
from ..rotations import enu_to_ned_quat, euler_to_quat, quat_normalize, quat_to_dcm
from ._common import axis_map, changed_rows, check_file, course_velocity, fail, guarded, rotate_to_body

__all__ = ["read_mapped_csv", "read_mapped", "mapping_for", "MAPPING_KEYS"]

#: Keys every stream table may set, overriding the top level's.
_CLOCK = ("file", "delimiter", "time", "time_unit", "time_offset")
#: The valid keys of each table of a mapping ("" is the top level).
MAPPING_KEYS: dict[str, tuple[str, ...]] = {
    "": _CLOCK + ("vehicle", "gps_course_is_heading", "declination_deg", "axes", "mount_matrix",
                  "mount_quaternion", "imu", "mag", "gps", "ref"),
    "imu": _CLOCK + ("gyro", "gyro_unit", "accel", "accel_unit", "accel_negate"),
    "mag": _CLOCK + ("columns", "unit", "held"),
    "gps": _CLOCK + ("position", "latlon_unit", "alt_unit", "velocity", "velocity_unit", "speed",
                     "course", "vel_d", "speed_unit", "course_unit", "held"),
    "ref": _CLOCK + ("quaternion", "euler", "unit", "frame", "body"),
}
#: ``mag.unit`` for a magnetometer whose scale is unknown (arbitrary or normalised): only its
#: direction is meaningful, so the stream is scaled to a median norm of ``NOMINAL_FIELD_UT``.
ARBITRARY = "arbitrary"
NOMINAL_FIELD_UT = 50.0
#: Mount matrices and quaternions must be orthonormal / unit to this tolerance.
MOUNT_TOL = 1e-6


@guarded("mapped CSV")
def read_mapped_csv(path: str | Path | None, *, mapping: str | Path | dict[str, Any] | None = None) -> SensorLog:
    """Read users' CSV files as the ``mapping`` (a file or a dict; default: the mapping file beside
    ``path``, see ``mapping_for``) describes, validated (``mpo_ahrs.validate``). ``path`` is the
    data file of the streams whose table names no ``file``; ``None`` if every stream names one."""
    from ..validate import validate_log

    log, locate, source = read_mapped(path, mapping)
    return validate_log(log, source, locate)


def read_mapped(
    path: str | Path | None, mapping: str | Path | dict[str, Any] | None
) -> tuple[SensorLog, Callable[[str, int], str], str]:
    """The log, unvalidated, with ``locate(kind, i)`` naming the file and line of each sample and
    the mapping's name (the validator's ``source``)."""
    if mapping is None:
        if path is None:
            raise LogError("a mapping is needed to read a CSV file of your own")
        mapping = mapping_for(path)
        if mapping is None:
            p = Path(path)
            raise fail(p, f"no mapping given and no {' or '.join(p.stem + s for s in MAPPING_SUFFIXES)} beside it")
    spec, where, base = _load(mapping)
    _check_keys(spec, "", where)
    for kind in ("imu", "mag", "gps", "ref"):
        if kind in spec:
            if not isinstance(spec[kind], dict):
                raise fail(where, f"{kind} must be a table ([{kind}]), got {spec[kind]!r}")
            _check_keys(spec[kind], kind, where)
    if "imu" not in spec:
        raise fail(where, "the mapping needs an [imu] table (gyro, accel)")
    plans = {kind: _Plan(kind, spec, where, base, path) for kind in ("imu", "mag", "gps", "ref") if kind in spec}
    tables = _read_files(plans, where)
    log = SensorLog(meta=_meta(spec, where, plans))
    lines: dict[str, tuple[str, np.ndarray]] = {}
    vehicle_ref = None
    for kind, plan in plans.items():
        t, block, line = plan.samples(tables[plan.file_key])
        data = _convert(kind, plan, t, block, log.meta)
        if kind == "ref" and plan.get("body", "sensor") == "vehicle":
            vehicle_ref = (t, data)
        else:
            log.add(kind, t, data)
        lines[kind] = (plan.file.name, line)
    log = rotate_to_body(log, *_mount(spec, where))
    if vehicle_ref is not None:
        log.add("ref", *vehicle_ref)

    def locate(kind: str, i: int) -> str:
        name, line = lines[kind]
        return f"{name} line {line[i]}"

    return log, locate, where


def _load(mapping: str | Path | dict[str, Any]) -> tuple[dict[str, Any], str, Path]:
    """The mapping, its name for messages and the folder its relative file names start from."""
    if isinstance(mapping, dict):
        return mapping, "<mapping>", Path.cwd()
    m = check_file(mapping)
    text = m.read_text(encoding="utf-8")
    try:
        spec = json.loads(text) if m.suffix == ".json" else tomllib.loads(text)
    except (ValueError, tomllib.TOMLDecodeError) as e:
        raise fail(m, f"bad mapping file: {e}") from None
    if not isinstance(spec, dict):
        raise fail(m, "a mapping is a table of keys")
    return spec, str(m), m.parent


def _check_keys(table: dict[str, Any], name: str, where: str) -> None:
    unknown = sorted(set(table) - set(MAPPING_KEYS[name]))
    if unknown:
        place = f"[{name}]" if name else "the top level"
        raise fail(where, f"unknown key(s) {', '.join(map(repr, unknown))} in {place}; valid keys: "
                          f"{', '.join(MAPPING_KEYS[name])}")


def _unit(kind: str, table: dict[str, Any], key: str, si: str, where: str, extra: tuple[str, ...] = ()) -> Any:
    """The factor to ``si`` of the unit ``table[key]`` names (default ``si``), or one of ``extra``."""
    name = table.get(key, si)
    if name in extra:
        return name
    if name not in UNITS[si]:
        raise fail(where, f"{kind}.{key} = {name!r}: one of {', '.join((*UNITS[si], *extra))} expected")
    return UNITS[si][name]


class _Plan:
    """Where one stream's samples are: its file, time column and unit, and its data columns."""

    def __init__(self, kind: str, spec: dict[str, Any], where: str, base: Path, path: str | Path | None):
        self.kind, self.table, self.where = kind, spec[kind], where
        merged = {k: self.table.get(k, spec.get(k)) for k in _CLOCK}
        if merged["file"] is not None:
            self.file = (base / str(merged["file"])).resolve()
        elif path is not None:
            self.file = Path(path)
        else:
            raise fail(where, f"[{kind}] names no file and no data file is given: set file = \"...\"")
        self.delimiter = merged["delimiter"] or ","
        if not isinstance(self.delimiter, str) or len(self.delimiter) != 1:
            raise fail(where, f"{kind}.delimiter = {self.delimiter!r}: one character expected")
        self.file_key = (self.file, self.delimiter)
        if merged["time"] is None:
            raise fail(where, f"[{kind}] has no time column: set time = \"...\" (top level or [{kind}])")
        self.time = self._names([merged["time"]], 1, "time")[0]
        self.time_factor = _unit(kind, {"time_unit": merged["time_unit"] or "s"}, "time_unit", "s", where)
        offset = merged["time_offset"] or 0.0
        if not isinstance(offset, (int, float)) or isinstance(offset, bool):
            raise fail(where, f"{kind}.time_offset = {offset!r}: a number of seconds expected")
        self.time_offset = float(offset)
        self.columns = self._data_columns()

    def get(self, key: str, default: Any = None) -> Any:
        return self.table.get(key, default)

    def _names(self, names: Any, n: int, key: str) -> list[str]:
        if not isinstance(names, list) or len(names) != n or not all(isinstance(c, str) for c in names):
            raise fail(self.where, f"{self.kind}.{key}: a list of {n} column names expected, got {names!r}")
        return names

    def _data_columns(self) -> dict[str, list[str]]:
        t, kind = self.table, self.kind
        if kind == "imu":
            return {"gyro": self._names(t.get("gyro"), 3, "gyro"), "accel": self._names(t.get("accel"), 3, "accel")}
        if kind == "mag":
            return {"columns": self._names(t.get("columns"), 3, "columns")}
        if kind == "ref":
            if ("quaternion" in t) == ("euler" in t):
                raise fail(self.where, "[ref] needs exactly one of quaternion = [w, x, y, z] or euler = [roll, pitch, yaw]")
            key = "quaternion" if "quaternion" in t else "euler"
            return {key: self._names(t[key], 4 if key == "quaternion" else 3, key)}
        cols = {"position": self._names(t.get("position"), 3, "position")}
        if "velocity" in t and ("speed" in t or "course" in t):
            raise fail(self.where, "[gps] takes velocity = [n, e, d] or speed and course, not both")
        if "velocity" in t:
            cols["velocity"] = self._names(t["velocity"], 3, "velocity")
        elif ("speed" in t) != ("course" in t):
            raise fail(self.where, "[gps] needs both speed and course (or neither: velocity from positions)")
        elif "speed" in t:
            cols["speed"] = self._names([t["speed"]], 1, "speed")
            cols["course"] = self._names([t["course"]], 1, "course")
            if "vel_d" in t:
                cols["vel_d"] = self._names([t["vel_d"]], 1, "vel_d")
        if "vel_d" in t and "speed" not in t:
            raise fail(self.where, "[gps] vel_d goes with speed and course (velocity holds its own)")
        return cols

    @property
    def data_names(self) -> list[str]:
        return [c for cols in self.columns.values() for c in cols]

    def samples(self, table: _Table) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Times (s), the data columns (m, k) and the file lines of the rows holding a sample."""
        from ..io._table import sample_rows

        names = self.data_names
        rows = sample_rows(table.filled, names, table.line, self.file, self.kind)
        if not len(rows):
            raise fail(self.file, f"no row holds a {self.kind} sample (columns {', '.join(names)})")
        no_time = rows[~table.filled[self.time][rows]]
        if len(no_time):
            raise fail(self.file, f"line {table.line[no_time[0]]}, column {self.time!r}: a {self.kind} sample "
                                  f"without a time")
        block = np.column_stack([table.values[c][rows] for c in names])
        if self.get("held", False):
            keep = changed_rows(block)
            rows, block = rows[keep], block[keep]
        t = table.values[self.time][rows] * self.time_factor + self.time_offset
        return t, block, table.line[rows]


class _Table:
    """The columns read from one file: values (NaN where empty), fill masks, file lines."""

    def __init__(self, values: dict[str, np.ndarray], filled: dict[str, np.ndarray], line: np.ndarray):
        self.values, self.filled, self.line = values, filled, line


def _read_files(plans: dict[str, _Plan], where: str) -> dict[tuple[Path, str], _Table]:
    """Each file once, with the columns its streams use."""
    from ..io._table import header_fields, iter_blocks

    wanted: dict[tuple[Path, str], list[_Plan]] = {}
    for plan in plans.values():
        wanted.setdefault(plan.file_key, []).append(plan)
    out = {}
    for (file, delimiter), users in wanted.items():
        check_file(file)
        with open(file, "rb") as f:
            first = f.readline()
            offset = f.tell()
        try:
            header = header_fields(first.decode("utf-8").lstrip("\ufeff").rstrip("\r\n"), delimiter)
        except UnicodeDecodeError as e:
            raise fail(file, f"not a UTF-8 text file ({e})") from None
        need = list(dict.fromkeys(c for p in users for c in [p.time, *p.data_names]))
        missing = [c for c in need if c not in header]
        if missing:
            raise fail(file, f"line 1: no column {', '.join(map(repr, missing))} (named in {where}); "
                             f"the columns are: {', '.join(header)}")
        dup = sorted({c for c in header if header.count(c) > 1 and c in need})
        if dup:
            raise fail(file, f"line 1: column(s) {', '.join(map(repr, dup))} appear more than once")
        # Unused header columns get unique placeholder names: pyarrow needs unique names.
        names = [c if c in need else f"\0{i}" for i, c in enumerate(header)]
        blocks = list(iter_blocks(file, offset, 2, names, need, delimiter=delimiter))
        if not blocks:
            raise fail(file, "no data rows after the header")
        values = {c: np.concatenate([b.values[c] for b in blocks]) for c in need}
        filled = {c: np.concatenate([b.filled[c] for b in blocks]) for c in need}
        out[(file, delimiter)] = _Table(values, filled, np.arange(2, 2 + len(values[need[0]])))
    return out


def _meta(spec: dict[str, Any], where: str, plans: dict[str, _Plan]) -> dict[str, Any]:
    vehicle = spec.get("vehicle", "unknown")
    if vehicle not in VEHICLES:
        raise fail(where, f"vehicle = {vehicle!r}: one of {', '.join(VEHICLES)} expected (see docs/vehicles.md)")
    meta: dict[str, Any] = {
        "source": ", ".join(dict.fromkeys(str(p.file) for p in plans.values())),
        "format": "csv_mapped", "mapping": where, "vehicle": vehicle, "mag_unit": "uT",
        "time_columns": {k: p.time for k, p in plans.items()},
    }
    if "gps_course_is_heading" in spec:
        if not isinstance(spec["gps_course_is_heading"], bool):
            raise fail(where, "gps_course_is_heading: true or false expected")
        meta["gps_course_is_heading"] = spec["gps_course_is_heading"]
    if "declination_deg" in spec:
        meta["declination_deg"] = float(spec["declination_deg"])
    return meta


def _convert(kind: str, plan: _Plan, t: np.ndarray, block: np.ndarray, meta: dict[str, Any]) -> np.ndarray:
    """A stream's columns in the units and layout of ``mpo_ahrs.log.STREAMS`` (sensor frame)."""
    where, tb = plan.where, plan.table
    if kind == "imu":
        gyro = block[:, :3] * _unit(kind, tb, "gyro_unit", "rad/s", where)
        acc = block[:, 3:] * _unit(kind, tb, "accel_unit", "m/s^2", where)
        return np.hstack([gyro, -acc if tb.get("accel_negate", False) else acc])
    if kind == "mag":
        factor = _unit(kind, tb, "unit", "uT", where, extra=(ARBITRARY,))
        if factor == ARBITRARY:
            median = float(np.median(np.linalg.norm(block, axis=1)))
            if not median > 0.0:
                raise fail(where, "mag.unit = 'arbitrary' but the median field norm is zero")
            factor = NOMINAL_FIELD_UT / median
            meta["mag_unit"] = (f"arbitrary: scaled to a median norm of {NOMINAL_FIELD_UT:g} uT, "
                                f"only the direction is meaningful")
        return block * factor
    if kind == "ref":
        if "quaternion" in plan.columns:
            q = quat_normalize(block)
        else:
            roll, pitch, yaw = (block * _unit(kind, tb, "unit", "rad", where)).T
            q = euler_to_quat(roll, pitch, yaw)
        frame = tb.get("frame", "NED")
        if frame not in ("NED", "ENU"):
            raise fail(where, f"ref.frame = {frame!r}: NED or ENU expected")
        if tb.get("body", "sensor") not in ("sensor", "vehicle"):
            raise fail(where, f"ref.body = {tb['body']!r}: 'sensor' or 'vehicle' expected")
        return enu_to_ned_quat(q) if frame == "ENU" else q
    # GPS
    latlon = _unit(kind, tb, "latlon_unit", "deg", where)
    pos = block[:, :3] * [latlon, latlon, _unit(kind, tb, "alt_unit", "m", where)]
    if "velocity" in plan.columns:
        vel = block[:, 3:6] * _unit(kind, tb, "velocity_unit", "m/s", where)
        meta["gps_velocity"] = "from the velocity columns"
    elif "speed" in plan.columns:
        speed_unit = _unit(kind, tb, "speed_unit", "m/s", where)
        course = block[:, 4] * _unit(kind, tb, "course_unit", "rad", where)
        vel_d = block[:, 5] * speed_unit if "vel_d" in plan.columns else 0.0
        vel = course_velocity(block[:, 3] * speed_unit, course, vel_d)
        meta["gps_velocity"] = "from speed and course" + ("" if "vel_d" in plan.columns else "; vel_d set to 0")
    else:
        from ..sim.geodesy import velocity_from_positions

        vel = velocity_from_positions(t, pos)
        meta["gps_velocity"] = "derived from the positions (central differences)"
        # The estimators then derive their own velocity, with its noise (gps_velocity_from_positions).
        meta["gps_position_only"] = True
    return np.hstack([pos, vel])


def _mount(spec: dict[str, Any], where: str) -> tuple[np.ndarray, str]:
    """The sensor-to-body rotation ``M`` (``v_b = M v_s``) the mapping declares, and its name."""
    given = [k for k in ("axes", "mount_matrix", "mount_quaternion") if k in spec]
    if len(given) > 1:
        raise fail(where, f"{' and '.join(given)}: give one mount rotation")
    if not given:
        return np.eye(3), "sensor FRD (no mount rotation)"
    key = given[0]
    if key == "axes":
        return axis_map(str(spec["axes"])), f"sensor {str(spec['axes']).upper()} mapped to FRD"
    try:
        value = np.asarray(spec[key], dtype=float)
    except (TypeError, ValueError):
        value = np.empty(0)
    if key == "mount_matrix":
        if value.shape != (3, 3) or not np.allclose(value @ value.T, np.eye(3), atol=MOUNT_TOL) \
                or not np.isclose(np.linalg.det(value), 1.0, atol=MOUNT_TOL):
            raise fail(where, f"mount_matrix = {spec[key]!r}: a 3x3 rotation matrix expected (orthonormal rows, "
                              f"determinant +1), rows of v_body = M v_sensor")
        return value, f"sensor rotated to the body by mount_matrix {value.tolist()}"
    if value.shape != (4,) or abs(np.linalg.norm(value) - 1.0) > MOUNT_TOL:
        raise fail(where, f"mount_quaternion = {spec[key]!r}: a unit quaternion [w, x, y, z] expected")
    return quat_to_dcm(value), f"sensor rotated to the body by mount_quaternion {value.tolist()}"
