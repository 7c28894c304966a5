"""Input a user can trust: users' CSV files through a mapping, time units, clocks, mounts, units,
position-only GPS, and the errors each mistake gets (file, line, column)."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from mpo_ahrs.cli import main
from mpo_ahrs.estimate import vehicle_settings
from mpo_ahrs.io import read_log, write_log
from mpo_ahrs.log import G0, LogError, SensorLog
from mpo_ahrs.readers.csvmap import MAPPING_KEYS
from mpo_ahrs.rotations import euler_to_quat, quat_multiply, quat_conj
from mpo_ahrs.sim import simulate

DEG = math.pi / 180.0


def imu_log(n: int = 3000, rate: float = 100.0, mag: bool = True, seed: int = 0) -> SensorLog:
    """A level sensor turning about its vertical at 0.5 rad/s, with a field that turns with it."""
    rng = np.random.default_rng(seed)
    t = np.arange(n) / rate
    gyro = np.column_stack([rng.normal(0, 0.01, n), rng.normal(0, 0.01, n), np.full(n, 0.5)])
    accel = np.column_stack([rng.normal(0, 0.05, (n, 2)), np.full(n, -G0)])
    log = SensorLog(meta={"vehicle": "car"}).add("imu", t, np.hstack([gyro, accel]))
    if mag:
        yaw = 0.5 * t
        log.add("mag", t, np.column_stack([20 * np.cos(yaw), -20 * np.sin(yaw), np.full(n, 44.0)]))
    return log


def rewrite_time(path: Path, factor: float, header: str | None = None) -> None:
    """Multiply the time column of our CSV by ``factor`` (a clock in another unit)."""
    lines = path.read_text().splitlines()
    start = next(i for i, line in enumerate(lines) if line.startswith("time"))
    if header:
        lines[start] = header + lines[start][len("time [s]"):]
    for i in range(start + 1, len(lines)):
        t, rest = lines[i].split(",", 1)
        lines[i] = f"{float(t) * factor!r},{rest}"
    path.write_text("\n".join(lines) + "\n")


# ------------------------------------------------------------------------------ time units

def test_milliseconds_read_as_seconds_blame_the_clock_not_the_gyro(tmp_path):
    """A 100 Hz log whose times are milliseconds under a 'time [s]' header: the error names the
    time column and says 'ms' (it used to blame the gyroscope's unit with a magnetometer, and pass
    without one, estimating garbage with exit code 0)."""
    for mag in (True, False):
        p = tmp_path / f"ms_{mag}.csv"
        write_log(imu_log(mag=mag), p)
        rewrite_time(p, 1000.0)
        with pytest.raises(LogError) as info:
            read_log(p)
        message = str(info.value)
        assert "column 'time [s]'" in message and "looks like ms read as seconds" in message, message
        assert "gyro" not in message and f"ms_{mag}.csv" in message
        assert "time [ms]" in message  # how to fix it
        assert main(["estimate", str(p), "-q", "-o", str(tmp_path / "est.csv")]) == 2


def test_time_units_in_the_header(tmp_path):
    log = imu_log()
    ref = tmp_path / "s.csv"
    write_log(log, ref)
    for unit, factor in (("ms", 1e3), ("us", 1e6), ("ns", 1e9)):
        p = tmp_path / f"{unit}.csv"
        write_log(log, p)
        rewrite_time(p, factor, header=f"time [{unit}]")
        got = read_log(p)
        np.testing.assert_allclose(got.t_imu, log.t_imu, rtol=1e-12, atol=1e-12)
        np.testing.assert_array_equal(got.gyro, log.gyro)


def test_seconds_declared_as_milliseconds_are_refused(tmp_path):
    p = tmp_path / "a.csv"
    write_log(imu_log(), p)
    rewrite_time(p, 1.0, header="time [ms]")  # 100 Hz data in seconds, said to be ms: 100 kHz
    with pytest.raises(LogError, match=r"column 'time \[ms\]'.*100000 Hz.*seconds declared as a smaller unit"):
        read_log(p)


# ------------------------------------------------------------------------- native CSV cells

def edited_csv(path: Path, edit) -> Path:
    """Our CSV of a 100-sample IMU log, its lines (a list) changed in place by ``edit``."""
    write_log(imu_log(100, mag=False), path)
    lines = path.read_text().splitlines()
    edit(lines)
    path.write_text("\n".join(lines) + "\n")
    return path


def set_cell(lines: list[str], i: int, j: int, text: str) -> None:
    cells = lines[i].split(",")
    cells[j] = text
    lines[i] = ",".join(cells)


def test_nan_cell_names_its_column_and_line(tmp_path):
    p = edited_csv(tmp_path / "nan.csv", lambda lines: set_cell(lines, 5, 2, "nan"))
    with pytest.raises(LogError, match=r"nan.csv: stream 'imu' sample 3 \(line 6\), column 'gyro_y'"):
        read_log(p)


def test_quoted_cells_are_read_and_an_unquoted_delimiter_is_named(tmp_path):
    quoted = edited_csv(tmp_path / "q.csv", lambda lines: set_cell(lines, 3, 0, f'"{lines[3].split(",")[0]}"'))
    np.testing.assert_array_equal(read_log(quoted).t_imu, imu_log(100, mag=False).t_imu)
    p = edited_csv(tmp_path / "q.csv", lambda lines: set_cell(lines, 4, 0, lines[4].split(",")[0] + ",1"))
    with pytest.raises(LogError, match=r"q.csv line 5: 8 fields, expected 7.*must be quoted"):
        read_log(p)


def test_duplicate_rows_are_refused_not_dropped(tmp_path):
    p = edited_csv(tmp_path / "dup.csv", lambda lines: lines.insert(11, lines[10]))
    with pytest.raises(LogError, match=r"sample 9 \(line 12\), column 'time \[s\]'.*duplicates sample 8 \(line 11\)"):
        read_log(p)


# ------------------------------------------------------------------------------ mappings

def write_user_files(tmp_path: Path, log: SensorLog, gps_velocity: bool = False) -> dict[str, Path]:
    """The log as a user's export: IMU and magnetometer at 100 Hz in ``imu.csv`` (time in ms,
    deg/s, g, gauss, a text column with quoted commas), GPS at 1 Hz in ``gps.csv`` (Unix time in
    s, no velocity unless asked)."""
    imu, mag = log["imu"], log["mag"]
    assert np.array_equal(imu.t, mag.t)
    t_ms = np.round(imu.t * 1000.0, 6)
    rows = ["t_ms,note,wx,wy,wz,fx,fy,fz,hx,hy,hz"]
    for i in range(len(imu)):
        w = imu.data[i, :3] / DEG
        f = imu.data[i, 3:] / G0
        h = mag.data[i] / 100.0
        rows.append(",".join([repr(float(t_ms[i])), '"a, b"', *map(repr, w.tolist()), *map(repr, f.tolist()),
                              *map(repr, h.tolist())]))
    (tmp_path / "imu.csv").write_text("\n".join(rows) + "\n")
    gps = log["gps"]
    rows = ["unix,lat,lon,alt" + (",vn,ve,vd" if gps_velocity else "")]
    for i in range(len(gps)):
        cells = [repr(float(gps.t[i]) + 1.7e9), *map(repr, gps.data[i, :3].tolist())]
        if gps_velocity:
            cells += list(map(repr, gps.data[i, 3:].tolist()))
        rows.append(",".join(cells))
    (tmp_path / "gps.csv").write_text("\n".join(rows) + "\n")
    mapping = tmp_path / "pair.mapping.toml"
    mapping.write_text(
        'vehicle = "car"\n'
        '[imu]\nfile = "imu.csv"\ntime = "t_ms"\ntime_unit = "ms"\n'
        'gyro = ["wx", "wy", "wz"]\ngyro_unit = "deg/s"\naccel = ["fx", "fy", "fz"]\naccel_unit = "g"\n'
        '[mag]\nfile = "imu.csv"\ntime = "t_ms"\ntime_unit = "ms"\ncolumns = ["hx", "hy", "hz"]\nunit = "G"\n'
        '[gps]\nfile = "gps.csv"\ntime = "unix"\ntime_offset = -1.7e9\nposition = ["lat", "lon", "alt"]\n'
        + ('velocity = ["vn", "ve", "vd"]\n' if gps_velocity else ""))
    return {"imu": tmp_path / "imu.csv", "gps": tmp_path / "gps.csv", "mapping": mapping}


def central_differences(t: np.ndarray, lla: np.ndarray) -> np.ndarray:
    """NED velocity by central differences (one-sided at the ends), written out independently of
    the library: WGS-84 meridian and prime-vertical radii at each fix."""
    a, f = 6378137.0, 1 / 298.257223563
    e2 = f * (2 - f)
    out = np.zeros((len(t), 3))
    for k in range(len(t)):
        i, j = max(k - 1, 0), min(k + 1, len(t) - 1)
        lat = math.radians(lla[k, 0])
        s2 = math.sin(lat) ** 2
        m = a * (1 - e2) / (1 - e2 * s2) ** 1.5 + lla[k, 2]
        n = (a / math.sqrt(1 - e2 * s2) + lla[k, 2]) * math.cos(lat)
        dt = t[j] - t[i]
        out[k] = [math.radians(lla[j, 0] - lla[i, 0]) * m / dt, math.radians(lla[j, 1] - lla[i, 1]) * n / dt,
                  -(lla[j, 2] - lla[i, 2]) / dt]
    return out


def quat_angle(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    d = quat_multiply(quat_conj(a), b)
    return 2 * np.arctan2(np.linalg.norm(d[:, 1:], axis=1), np.abs(d[:, 0]))


def test_acceptance_user_csv_pair_matches_the_native_format(tmp_path):
    """IMU at 100 Hz with 'time [ms]', deg/s and g, GPS at 1 Hz in its own file without velocity:
    `estimate --mapping` gives the estimates of the same data in the native format to 1e-9 rad."""
    sim = simulate("car", 5, duration_s=120.0)
    files = write_user_files(tmp_path, sim)
    # The native file: the same numbers in SI units, the GPS velocity by central differences (for
    # display) and, as the mapping's reader says of a GPS without velocity, marked position-only:
    # the estimators derive the velocity from the positions in the core on both routes.
    imu_t = np.round(sim["imu"].t * 1000.0, 6) * 1e-3
    native = SensorLog(meta={"vehicle": "car", "gps_position_only": True})
    native.add("imu", imu_t, np.hstack([(sim["imu"].data[:, :3] / DEG) * DEG, (sim["imu"].data[:, 3:] / G0) * G0]))
    native.add("mag", imu_t, (sim["mag"].data / 100.0) * 100.0)
    gt = (sim["gps"].t + 1.7e9) - 1.7e9
    native.add("gps", gt, np.hstack([sim["gps"].data[:, :3], central_differences(gt, sim["gps"].data[:, :3])]))
    write_log(native, tmp_path / "native.csv")
    for estimator in ("ekf", "eskf"):
        a, b = tmp_path / f"mapped_{estimator}.csv", tmp_path / f"native_{estimator}.csv"
        assert main(["estimate", "--mapping", str(files["mapping"]), "--estimator", estimator, "-q",
                     "-o", str(a)]) == 0
        assert main(["estimate", str(tmp_path / "native.csv"), "--estimator", estimator, "-q", "-o", str(b)]) == 0
        ea, eb = read_log(a, required=())["est"], read_log(b, required=())["est"]
        np.testing.assert_allclose(ea.t, eb.t, rtol=0, atol=1e-12)
        assert np.isfinite(ea.data).all() and len(ea) == len(sim["imu"])
        assert quat_angle(ea.data[:, :4], eb.data[:, :4]).max() < 1e-9, estimator


def test_mapping_reads_units_clocks_and_derives_gps_velocity(tmp_path):
    sim = simulate("car", 2, duration_s=60.0, ideal=True)
    files = write_user_files(tmp_path, sim)
    log = read_log(None, mapping=files["mapping"])
    np.testing.assert_allclose(log.t_imu, sim["imu"].t, atol=1e-9)
    np.testing.assert_allclose(log.gyro, sim["imu"].data[:, :3], rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(log.accel, sim["imu"].data[:, 3:], rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(log["mag"].data, sim["mag"].data, rtol=1e-12)
    np.testing.assert_allclose(log["gps"].t, sim["gps"].t, atol=1e-6)  # the declared offset
    assert "derived from the positions" in log.meta["gps_velocity"]
    # Against the simulator's velocity (independent: the trajectory's own derivative; ideal
    # sensors, so no position noise): a 2 s chord of a car's manoeuvres is within 0.15 m/s RMS.
    err = log["gps"].data[1:-1, 3:6] - sim["gps"].data[1:-1, 3:6]
    assert np.sqrt(np.mean(err**2)) < 0.15, np.sqrt(np.mean(err**2))
    assert log.meta["vehicle"] == "car" and "gps_course_is_heading" not in log.meta
    assert vehicle_settings(log.meta)["gps_course_is_heading"] is True


def test_position_only_velocity_on_a_turn():
    """A constant-rate turn (radius 50 m, 10 m/s) sampled at 1 Hz: the central difference is
    parallel to the velocity; its length is the chord's, sin(x)/x of the speed."""
    from mpo_ahrs.sim.geodesy import ned_to_lla, velocity_from_positions

    t = np.arange(60.0)
    w, r = 0.2, 50.0
    ned = np.column_stack([r * np.sin(w * t), r * (1 - np.cos(w * t)), -0.5 * t])
    vel = np.column_stack([r * w * np.cos(w * t), r * w * np.sin(w * t), np.full(len(t), -0.5)])
    got = velocity_from_positions(t, ned_to_lla(ned, (47.4, 8.5, 400.0)))[1:-1]
    course = np.arctan2(got[:, 1], got[:, 0]) - np.arctan2(vel[1:-1, 1], vel[1:-1, 0])
    assert np.abs((course + np.pi) % (2 * np.pi) - np.pi).max() < 1e-5
    np.testing.assert_allclose(np.hypot(got[:, 0], got[:, 1]), r * w * np.sin(w) / w, rtol=1e-4)
    np.testing.assert_allclose(got[:, 2], -0.5, atol=1e-9)


def minimal(tmp_path: Path, n: int = 500, **extra) -> Path:
    log = imu_log(n, mag=False)
    rows = ["t,wx,wy,wz,fx,fy,fz"] + [",".join(map(repr, [float(log.t_imu[i]), *log["imu"].data[i].tolist()]))
                                      for i in range(n)]
    p = tmp_path / "m.csv"
    p.write_text("\n".join(rows) + "\n")
    return p


IMU_TABLE = {"gyro": ["wx", "wy", "wz"], "accel": ["fx", "fy", "fz"]}


def test_unknown_mapping_keys_are_refused_with_the_valid_ones(tmp_path):
    p = minimal(tmp_path)
    with pytest.raises(LogError, match=r"unknown key\(s\) 'vehicel' in the top level; valid keys: file, "):
        read_log(p, mapping={"time": "t", "vehicel": "car", "imu": IMU_TABLE})
    with pytest.raises(LogError, match=r"unknown key\(s\) 'gyro_units' in \[imu\]; valid keys: .*gyro_unit"):
        read_log(p, mapping={"time": "t", "imu": {**IMU_TABLE, "gyro_units": "deg/s"}})
    with pytest.raises(LogError, match=r"vehicle = 'boat': one of car, aircraft, multicopter, handheld, unknown, flight"):
        read_log(p, mapping={"time": "t", "vehicle": "boat", "imu": IMU_TABLE})
    assert "time_offset" in MAPPING_KEYS["gps"] and "body" in MAPPING_KEYS["ref"]


def test_mapping_units_tesla_and_others(tmp_path):
    log = imu_log(500)
    rows = ["t,wx,wy,wz,fx,fy,fz,bx,by,bz"]
    for i in range(500):
        rows.append(",".join(map(repr, [float(log.t_imu[i]), *(log.gyro[i] * 60 / (2 * math.pi)).tolist(),
                                        *log.accel[i].tolist(), *(log["mag"].data[i] * 1e-6).tolist()])))
    p = tmp_path / "t.csv"
    p.write_text("\n".join(rows) + "\n")
    got = read_log(p, mapping={"time": "t", "imu": {**IMU_TABLE, "gyro_unit": "rpm", "accel_unit": "m/s^2"},
                               "mag": {"columns": ["bx", "by", "bz"], "unit": "T"}})
    np.testing.assert_allclose(got["mag"].data, log["mag"].data, rtol=1e-12)
    np.testing.assert_allclose(got.gyro, log.gyro, rtol=1e-12, atol=1e-15)
    arbitrary = read_log(p, mapping={"time": "t", "imu": {**IMU_TABLE, "gyro_unit": "rpm"},
                                     "mag": {"columns": ["bx", "by", "bz"], "unit": "arbitrary"}})
    norm = np.linalg.norm(arbitrary["mag"].data, axis=1)
    np.testing.assert_allclose(np.median(norm), 50.0)
    np.testing.assert_allclose(arbitrary["mag"].data / norm[:, None],
                               log["mag"].data / np.linalg.norm(log["mag"].data, axis=1)[:, None], atol=1e-12)
    assert "only the direction" in arbitrary.meta["mag_unit"]


def test_mount_rotation_as_axes_matrix_or_quaternion(tmp_path):
    p = minimal(tmp_path)
    base = {"time": "t", "imu": IMU_TABLE}
    by_axes = read_log(p, mapping={**base, "axes": "RBD"})
    m = [[0, -1, 0], [1, 0, 0], [0, 0, 1]]  # sensor x right, y back: v_b = M v_s
    by_matrix = read_log(p, mapping={**base, "mount_matrix": m})
    q = np.ravel(euler_to_quat(0.0, 0.0, math.pi / 2))  # the sensor yawed 90 degrees right
    by_quat = read_log(p, mapping={**base, "mount_quaternion": q.tolist()})
    np.testing.assert_allclose(by_matrix["imu"].data, by_axes["imu"].data, atol=1e-12)
    np.testing.assert_allclose(by_quat["imu"].data, by_axes["imu"].data, atol=1e-12)
    raw = read_log(p, mapping=base)
    np.testing.assert_allclose(by_axes.gyro[:, 0], -raw.gyro[:, 1])  # the sensor's y points back
    with pytest.raises(LogError, match="mount_matrix .* a 3x3 rotation matrix expected"):
        read_log(p, mapping={**base, "mount_matrix": [[1, 0, 0], [0, 1, 0], [0, 0, -1]]})
    with pytest.raises(LogError, match="give one mount rotation"):
        read_log(p, mapping={**base, "axes": "FRD", "mount_matrix": m})


def test_reference_of_the_vehicle_or_of_the_sensor(tmp_path):
    n = 200
    t = np.arange(n) * 0.01
    rows = ["t,wx,wy,wz,fx,fy,fz,roll,pitch,yaw"] + [
        f"{float(t[i])!r},0,0,0,0,0,-9.81,0,0,30" for i in range(n)]
    p = tmp_path / "r.csv"
    p.write_text("\n".join(rows) + "\n")
    base = {"time": "t", "imu": IMU_TABLE, "axes": "RBD"}
    ref = {"euler": ["roll", "pitch", "yaw"], "unit": "deg"}
    sensor = read_log(p, mapping={**base, "ref": ref})["ref"].data
    vehicle = read_log(p, mapping={**base, "ref": {**ref, "body": "vehicle"}})["ref"].data
    np.testing.assert_allclose(vehicle, np.tile(euler_to_quat(0.0, 0.0, math.radians(30)), (n, 1)), atol=1e-12)
    # The sensor's x points right: the vehicle's heading is the sensor's minus 90 degrees.
    np.testing.assert_allclose(np.abs(sensor), np.abs(np.tile(euler_to_quat(0.0, 0.0, math.radians(-60)), (n, 1))),
                               atol=1e-12)


def test_gps_speed_and_course_are_converted(tmp_path):
    p = minimal(tmp_path)
    g = tmp_path / "g.csv"
    g.write_text("time,la,lo,h,kmh,cog\n" + "".join(f"{k}.0,47.0,8.0,400,36,30\n" for k in range(5)))
    log = read_log(p, mapping={"time": "t", "imu": IMU_TABLE,
                               "gps": {"file": str(g), "time": "time", "position": ["la", "lo", "h"],
                                       "speed": "kmh", "speed_unit": "km/h", "course": "cog",
                                       "course_unit": "deg"}})
    np.testing.assert_allclose(log["gps"].data[:, 3:], [[10 * math.cos(math.radians(30)),
                                                         10 * math.sin(math.radians(30)), 0.0]] * 5)
    assert log.meta["gps_velocity"] == "from speed and course; vel_d set to 0"


def test_streams_on_different_clocks_need_an_offset(tmp_path):
    p = minimal(tmp_path)
    g = tmp_path / "g.csv"
    g.write_text("unix,la,lo,h\n" + "".join(f"{1.7e9 + k!r},47.0,8.0,400\n" for k in range(5)))
    spec = {"time": "t", "imu": IMU_TABLE, "gps": {"file": str(g), "time": "unix", "position": ["la", "lo", "h"]}}
    with pytest.raises(LogError, match=r"stream 'gps' \(column 'unix'\) spans .* do not overlap.*time_offset"):
        read_log(p, mapping=spec)
    spec["gps"]["time_offset"] = -1.7e9
    assert len(read_log(p, mapping=spec)["gps"]) == 5


def test_mapped_errors_name_file_line_and_column(tmp_path):
    p = minimal(tmp_path, 50)
    lines = p.read_text().splitlines()
    lines[7] = lines[7].replace(",", ",x", 1)
    p.write_text("\n".join(lines) + "\n")
    with pytest.raises(LogError, match=r"m.csv line 8, column 'wx': cannot read 'x"):
        read_log(p, mapping={"time": "t", "imu": IMU_TABLE})
    p = minimal(tmp_path, 50)
    lines = p.read_text().splitlines()
    lines.insert(20, lines[19])
    p.write_text("\n".join(lines) + "\n")
    with pytest.raises(LogError, match=r"<mapping>: stream 'imu' sample 19 \(m.csv line 21\), column 't'.*duplicates"):
        read_log(p, mapping={"time": "t", "imu": IMU_TABLE})
    with pytest.raises(LogError, match=r"m.csv: line 1: no column 'gx' \(named in <mapping>\); the columns are: t, wx"):
        read_log(p, mapping={"time": "t", "imu": {**IMU_TABLE, "gyro": ["gx", "wy", "wz"]}})


def test_cli_mapping_option_reads_read_only_data_in_place(tmp_path):
    data = tmp_path / "data"
    data.mkdir()
    p = minimal(data)
    mapping = tmp_path / "elsewhere.toml"
    mapping.write_text('time = "t"\n[imu]\ngyro = ["wx", "wy", "wz"]\naccel = ["fx", "fy", "fz"]\n')
    data.chmod(0o555)
    try:
        out = tmp_path / "est.csv"
        assert main(["estimate", str(p), "--mapping", str(mapping), "-q", "-o", str(out)]) == 0
        assert len(read_log(out, required=())["est"]) == 500
    finally:
        data.chmod(0o755)


def test_a_mapping_beside_the_file_wins_over_a_native_looking_header(tmp_path):
    p = minimal(tmp_path)
    p.write_text(p.read_text().replace("t,wx", "time [s],wx", 1))  # looks like ours, is not
    (tmp_path / "m.mapping.toml").write_text(
        'time = "time [s]"\n[imu]\ngyro = ["wx", "wy", "wz"]\naccel = ["fx", "fy", "fz"]\n')
    log = read_log(p)
    assert log.meta["format"] == "csv_mapped" and len(log["imu"]) == 500
    out = tmp_path / "est.csv"
    assert main(["estimate", str(p), "-q", "-o", str(out)]) == 0


def test_gps_clock_in_milliseconds_is_named(tmp_path):
    p = minimal(tmp_path)
    g = tmp_path / "g.csv"
    g.write_text("t,la,lo,h\n" + "".join(f"{1000.0 * k!r},47.0,8.0,400\n" for k in range(5)))
    spec = {"time": "t", "imu": IMU_TABLE, "gps": {"file": str(g), "position": ["la", "lo", "h"]}}
    with pytest.raises(LogError, match=r"stream 'gps' sample 0 \(g.csv line 2\), column 't'.*looks like ms read as"):
        read_log(p, mapping=spec)
    spec["gps"]["time_unit"] = "ms"
    assert len(read_log(p, mapping=spec)["gps"]) == 5
