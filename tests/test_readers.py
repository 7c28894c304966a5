"""Readers of foreign formats: unit/axis conversions on the real shared logs and on synthetic files
written with the same libraries, and robustness to truncated, corrupted, empty and incomplete input.

Independent checks used: the raw values through the parser itself (pyulog, scipy, numpy, h5py)
converted by hand; gravity (the converted specific force at rest, rotated by the converted
reference, must be (0, 0, −g) in NED, and its tilt must match the reference's roll and pitch);
the geomagnetic field pointing down in the northern hemisphere.
"""

from __future__ import annotations

import datetime as dt
import json
import os
import time
import warnings
from pathlib import Path

import h5py
import numpy as np
import pytest
import scipy.io
from pyulog import ULog

from mpo_ahrs.log import LogError, SensorLog
from mpo_ahrs.readers import (
    FORMATS, DuplicateSamplesWarning, detect_format, list_broad_trials, read_broad_trial, read_foreign, read_thor,
    read_dataflash, read_mapped_csv, read_nmea, read_rosbag, read_ulog, read_xio_csv,
)
from mpo_ahrs.rotations import euler_to_quat, quat_rotate, quat_to_euler, tilt_from_accel, wrap_pi

SHARED = Path(os.environ.get("MPO_AHRS_SHARED", Path(__file__).resolve().parents[1] / ".." / "shared"))
DATA = SHARED / "data"
SAMPLE = DATA / "px4" / "sample.ulg"
SITL = DATA / "px4" / "sitl_with_groundtruth.ulg"
THOR = DATA / "umn_thor" / "thor_flight75.mat"
XIO = DATA / "xio_fusion" / "sensor_data.csv"
BROAD_DIR = DATA / "broad"
BROAD_TRIAL = BROAD_DIR / "02_undisturbed_slow_rotation_B.hdf5"
G = 9.81


# ---------------------------------------------------------------------------------------- helpers

def rest_samples(log: SensorLog, window_s: float = 1.0) -> np.ndarray:
    """IMU sample indices in the middle of windows where the IMU is still (low rate, |f| ≈ g),
    restricted to the reference's time span."""
    t = log.t_imu
    quiet = (np.linalg.norm(log.gyro, axis=1) < 0.05) & (np.abs(np.linalg.norm(log.accel, axis=1) - G) < 0.3)
    n = max(1, int(window_s / np.median(np.diff(t))))
    still = np.convolve(quiet.astype(int), np.ones(n, int), "valid") == n
    idx = np.flatnonzero(still) + n // 2
    ref_t = log["ref"].t
    return idx[(t[idx] > ref_t[0]) & (t[idx] < ref_t[-1])]


def ref_at(log: SensorLog, t: np.ndarray) -> np.ndarray:
    """The reference quaternion nearest before each time (no interpolation across gaps)."""
    r = log["ref"]
    return r.data[np.clip(np.searchsorted(r.t, t, side="right") - 1, 0, len(r) - 1)]


def assert_tilt_agrees(log: SensorLog, max_deg: float, min_samples: int = 500) -> None:
    """At rest, the accelerometer's roll/pitch match the reference's, and the specific force
    rotated to NED by the reference is (0, 0, −g)."""
    idx = rest_samples(log)
    assert len(idx) >= min_samples
    q = ref_at(log, log.t_imu[idx])
    roll, pitch, _ = quat_to_euler(q)
    a_roll, a_pitch = tilt_from_accel(log.accel[idx])
    assert np.degrees(np.abs(wrap_pi(roll - a_roll))).max() < max_deg
    assert np.degrees(np.abs(pitch - a_pitch)).max() < max_deg
    f_ned = quat_rotate(q, log.accel[idx]).mean(axis=0)
    assert f_ned[2] == pytest.approx(-G, abs=0.15)
    assert np.hypot(f_ned[0], f_ned[1]) < 0.1


def rewrite_ulog(src: Path, dst: Path, keep: set[str], edit=None) -> None:
    """Write a synthetic ULog with pyulog: the datasets of ``src`` named in ``keep``, optionally
    modified in place by ``edit(ulog)``."""
    u = ULog(str(src))
    u.data_list[:] = [d for d in u.data_list if d.name in keep]
    if edit is not None:
        edit(u)
    u.write_ulog(str(dst))


def set_samples(ds, n: int, values: dict[str, np.ndarray]) -> None:
    """Give dataset ``ds`` ``n`` samples: ``values`` where given, else its first sample repeated."""
    for f in ds.field_data:
        name = f.field_name
        ds.data[name] = np.asarray(values[name] if name in values else np.repeat(ds.data[name][:1], n),
                                   dtype=ds.data[name].dtype)


# ------------------------------------------------------------------------------------- PX4 ULog

@pytest.fixture(scope="module")
def sample_log() -> SensorLog:
    return read_ulog(SAMPLE)


@pytest.fixture(scope="module")
def sample_raw() -> ULog:
    return ULog(str(SAMPLE))


def test_ulog_old_layout_streams_units_and_time_base(sample_log, sample_raw):
    sc = sample_raw.get_dataset("sensor_combined").data
    imu = sample_log["imu"]
    # µs -> s on the log's own clock, not shifted.
    np.testing.assert_allclose(imu.t, sc["timestamp"] * 1e-6)
    np.testing.assert_allclose(imu.data[:, 0], sc["gyro_rad[0]"], rtol=1e-6)
    np.testing.assert_allclose(imu.data[:, 5], sc["accelerometer_m_s2[2]"], rtol=1e-6)
    assert 240 < 1 / np.median(np.diff(imu.t)) < 255
    # Magnetometer held between its samples: one sample per distinct magnetometer timestamp.
    t_mag = sc["timestamp"].astype(np.int64) + sc["magnetometer_timestamp_relative"]
    mag = sample_log["mag"]
    assert len(mag) == len(np.unique(t_mag))
    np.testing.assert_allclose(mag.t, np.unique(t_mag) * 1e-6)
    # gauss -> µT: the Earth's field is 25-65 µT.
    first = np.flatnonzero(t_mag == t_mag.min())[0]
    assert mag.data[0, 0] == pytest.approx(100 * sc["magnetometer_ga[0]"][first], rel=1e-6)
    assert 40 < np.median(np.linalg.norm(mag.data, axis=1)) < 60
    np.testing.assert_allclose(np.linalg.norm(sample_log["ref"].data, axis=1), 1.0, atol=1e-9)


def test_ulog_meta_from_parameters(sample_log):
    m = sample_log.meta
    assert m["vehicle"] == "multicopter" and m["mav_type"] == 2 and m["gps_course_is_heading"] is False
    assert m["estimator"] == "attitude_estimator_q"  # SYS_MC_EST_GROUP = 1
    assert m["declination_deg"] == 0.0 and m["declination_source"].startswith("ATT_MAG_DECL")
    assert m["onboard_params"]["SYS_MC_EST_GROUP"] == 1
    json.dumps(m)  # meta must stay JSON-serialisable


def test_ulog_onboard_attitude_is_body_frd_to_ned(sample_log):
    # The onboard q is FRD -> NED: at rest its tilt equals the accelerometer's.
    assert_tilt_agrees(sample_log, max_deg=1.5)
    # And the magnetic field it implies points down (northern hemisphere).
    mag = sample_log["mag"]
    m_ned = quat_rotate(ref_at(sample_log, mag.t), mag.data)
    incl = np.degrees(np.arctan2(m_ned[:, 2], np.hypot(m_ned[:, 0], m_ned[:, 1])))
    assert 50 < np.median(incl) < 75


def test_ulog_new_layout_gps_groundtruth_and_declination():
    log = read_ulog(SITL)
    raw = ULog(str(SITL))
    assert log.meta["reference"] == "groundtruth" and log.meta["topics"]["mag"] == "vehicle_magnetometer"
    gps_raw = raw.get_dataset("vehicle_gps_position").data
    fix = gps_raw["fix_type"] >= 3
    assert len(log["gps"]) == fix.sum()
    np.testing.assert_allclose(log["gps"].column("lat"), gps_raw["lat"][fix] * 1e-7)
    np.testing.assert_allclose(log["gps"].column("alt"), gps_raw["alt"][fix] * 1e-3)
    np.testing.assert_allclose(log["gps"].column("vel_e"), gps_raw["vel_e_m_s"][fix], rtol=1e-6)
    assert 47 < log["gps"].column("lat")[0] < 48 and 8 < log["gps"].column("lon")[0] < 9
    assert log.meta["estimator"] == "ekf2"
    assert log.meta["declination_deg"] == pytest.approx(raw.initial_parameters["EKF2_MAG_DECL"])
    # One time base: every stream lies within the log's time span.
    for s in log.streams.values():
        assert raw.start_timestamp * 1e-6 - 0.1 <= s.t[0] and s.t[-1] <= raw.last_timestamp * 1e-6 + 0.1
    assert_tilt_agrees(log, max_deg=1.0)
    onboard = read_ulog(SITL, reference="onboard")
    assert onboard.meta["reference"] == "onboard" and len(onboard["ref"]) != len(log["ref"])
    assert_tilt_agrees(onboard, max_deg=1.0)


def test_ulog_sensor_gps_int_and_float_layouts_agree(tmp_path):
    """PX4 >= 1.14 logs float64 latitude_deg/longitude_deg/altitude_msl_m instead of 1e-7 deg and
    mm integers: a synthetic log with the newer fields reads the same fixes."""
    keep = {"sensor_combined", "sensor_gps"}
    old = tmp_path / "int.ulg"
    rewrite_ulog(SITL, old, keep)
    renamed = {"lat": ("double", "latitude_deg", 1e-7), "lon": ("double", "longitude_deg", 1e-7),
               "alt": ("double", "altitude_msl_m", 1e-3)}

    def to_float_fields(u):
        fmt = u.message_formats["sensor_gps"]
        fmt.fields = [(renamed[n][0], a, renamed[n][1]) if n in renamed else (t, a, n) for t, a, n in fmt.fields]
        ds = next(d for d in u.data_list if d.name == "sensor_gps")
        for f in ds.field_data:
            if f.field_name in renamed:
                typ, name, scale = renamed[f.field_name]
                ds.data[name] = ds.data.pop(f.field_name) * scale
                f.type_str, f.field_name = typ, name

    new = tmp_path / "float.ulg"
    rewrite_ulog(SITL, new, keep, to_float_fields)
    a, b = read_ulog(old)["gps"], read_ulog(new)["gps"]
    assert len(a) >= 2 and a.data.shape == b.data.shape
    np.testing.assert_allclose(b.data, a.data, rtol=0, atol=1e-9)
    assert 47 < b.column("lat")[0] < 48 and 400 < b.column("alt")[0] < 600


def test_ulog_reference_option_errors():
    with pytest.raises(LogError, match="vehicle_attitude_groundtruth"):
        read_ulog(SAMPLE, reference="groundtruth")
    with pytest.raises(LogError, match="reference must be"):
        read_ulog(SAMPLE, reference="best")
    assert "ref" not in read_ulog(SAMPLE, reference="none")


def test_ulog_separate_topics_merge_and_instance_choice(tmp_path):
    """Synthetic log without sensor_combined: gyro and accel at different rates and phases, three
    instances each (sensor_selection names instance 0's device), two equal sensor_mag instances."""
    dst = tmp_path / "separate.ulg"
    t_g = 1_000_000 + 4000 * np.arange(200)  # 250 Hz
    t_a = 1_002_000 + 8000 * np.arange(100)  # 125 Hz, 2 ms later

    def edit(u):
        for d in u.data_list:
            if d.name == "sensor_gyro":
                set_samples(d, 200, {"timestamp": t_g, "timestamp_sample": t_g,
                                     "x": np.full(200, 0.1 * (d.multi_id + 1))})
            elif d.name == "sensor_accel":
                # Linear in time, so linear interpolation onto the gyro times is exact.
                set_samples(d, 100, {"timestamp": t_a, "timestamp_sample": t_a,
                                     "x": (t_a - 1e6) * 1e-6, "z": np.full(100, -9.8)})

    rewrite_ulog(SITL, dst, {"sensor_gyro", "sensor_accel", "sensor_selection", "sensor_mag",
                             "vehicle_attitude"}, edit)
    with pytest.raises(LogError, match=r"sensor_mag.*instances.*0 \(11 samples.*1 \(11 samples.*instances="):
        read_ulog(dst)
    log = read_ulog(dst, instances={"sensor_mag": 1})
    imu = log["imu"]
    assert log.meta["topics"]["imu"] == "sensor_gyro[0] + sensor_accel[0]"  # sensor_selection's device
    assert log.meta["topics"]["mag"].startswith("sensor_mag[1]")
    np.testing.assert_allclose(imu.data[:, 0], 0.1, rtol=1e-6)
    inside = (t_g >= t_a[0]) & (t_g <= t_a[-1])
    np.testing.assert_allclose(imu.t, t_g[inside] * 1e-6)
    np.testing.assert_allclose(imu.data[:, 3], imu.t - 1.0, atol=1e-6)
    with pytest.raises(LogError, match="no instance 5"):
        read_ulog(dst, instances={"sensor_gyro": 5, "sensor_mag": 1})


def test_ulog_missing_imu_topics(tmp_path):
    dst = tmp_path / "noimu.ulg"
    rewrite_ulog(SITL, dst, {"vehicle_attitude", "vehicle_gps_position"})
    with pytest.raises(LogError, match=r"noimu.ulg: no IMU data: needs topic sensor_combined.*vehicle_attitude"):
        read_ulog(dst)


def test_ulog_truncated_and_salvage(tmp_path):
    raw = SITL.read_bytes()
    cut = tmp_path / "cut.ulg"
    cut.write_bytes(raw[: len(raw) - 5])
    with pytest.raises(LogError, match=r"cut.ulg: truncated.*salvage=True"):
        read_ulog(cut)
    log = read_ulog(cut, salvage=True)
    assert "salvaged" in log.meta and len(log["imu"]) > 1000
    head = tmp_path / "head.ulg"
    head.write_bytes(raw[:12])
    with pytest.raises(LogError, match="shorter than the 16-byte ULog header"):
        read_ulog(head)


# ----------------------------------------------------------------------------------- UMN Thor

@pytest.fixture(scope="module")
def thor_log() -> SensorLog:
    return read_thor(THOR)


@pytest.fixture(scope="module")
def thor_raw():
    return scipy.io.loadmat(THOR, squeeze_me=True, struct_as_record=False)["flight_data"]


def test_thor_streams_and_held_gps(thor_log, thor_raw):
    fd = thor_raw
    assert 1 / np.median(np.diff(thor_log.t_imu)) == pytest.approx(50, rel=1e-3)
    # imuStatus 0 only on row 0; the onboard bias estimate added back (raw sensor output).
    np.testing.assert_allclose(thor_log.accel[:, 2], fd.az[1:] + fd.az_bias[1:])
    gps = thor_log["gps"]
    # Fixes: the rows where GPS_TOW takes a new (non-zero) value.
    tow = fd.GPS_TOW
    rows = [i for i in range(len(tow)) if tow[i] > 0 and (i == 0 or tow[i] != tow[i - 1])]
    assert len(gps) == len(rows) == len(np.unique(tow[tow > 0]))
    np.testing.assert_allclose(gps.t, fd.time[rows])
    np.testing.assert_allclose(gps.column("vel_n"), fd.vn[rows])
    np.testing.assert_allclose(gps.column("lat"), fd.lat[rows])
    # Normalised field scaled to the site's field strength.
    assert thor_log.meta["mag_normalised"] is True
    np.testing.assert_allclose(thor_log["mag"].data[:, 2], -fd.hz[1:] * thor_log.meta["mag_scale_ut"])
    assert thor_log.meta["mag_calibrated"] is False
    assert np.median(np.linalg.norm(thor_log["mag"].data, axis=1)) == pytest.approx(55.9, rel=0.05)


def test_thor_reference_quaternion_matches_euler(thor_log, thor_raw):
    q = thor_log["ref"].data
    np.testing.assert_allclose(np.linalg.norm(q, axis=1), 1.0, atol=1e-12)
    # From the filter's first valid solution on, coasting through a 2 s GPS outage.
    valid = np.arange(len(thor_raw.time)) >= np.argmax(thor_raw.navValid == 0)
    assert len(q) == valid.sum() and thor_log["ref"].t[0] == pytest.approx(24.8, abs=0.05)
    (a, b), = thor_log.meta["ref_coasting_spans_s"]
    assert thor_raw.navValid[(thor_raw.time >= a) & (thor_raw.time <= b)].all()
    assert b - a == pytest.approx(2.0, abs=0.05)
    roll, pitch, yaw = quat_to_euler(q)
    np.testing.assert_allclose(wrap_pi(roll - thor_raw.phi[valid]), 0, atol=1e-9)
    np.testing.assert_allclose(pitch, thor_raw.theta[valid], atol=1e-9)
    np.testing.assert_allclose(wrap_pi(yaw - thor_raw.psi[valid]), 0, atol=1e-9)


def test_thor_specific_force_frd_and_tilt_at_rest():
    # At rest on the ground, level-ish, the FRD specific force is about (0, 0, −g). The onboard
    # attitude agrees with the accelerometer that its filter corrected (the logged values).
    logged = read_thor(THOR, imu="logged")
    assert logged.meta["imu_biases_restored"] is False
    assert_tilt_agrees(logged, max_deg=5.0)
    idx = rest_samples(logged)
    roll, pitch, _ = quat_to_euler(ref_at(logged, logged.t_imu[idx]))
    a_roll, a_pitch = tilt_from_accel(logged.accel[idx])
    # Typical agreement is much tighter than the worst sample.
    assert np.degrees(np.sqrt(np.mean(wrap_pi(roll - a_roll) ** 2))) < 2.0
    assert np.degrees(np.sqrt(np.mean((pitch - a_pitch) ** 2))) < 2.0


def test_thor_raw_imu_has_no_step_at_filter_start(thor_log):
    # The logged gyro is bias-corrected from the onboard filter's first valid solution on, so it
    # steps there by the bias estimate; the restored raw output does not (the aircraft is at rest).
    logged = read_thor(THOR, imu="logged")
    t0 = thor_log["ref"].t[0]
    before = (thor_log.t_imu > t0 - 5) & (thor_log.t_imu < t0)
    after = (thor_log.t_imu >= t0) & (thor_log.t_imu < t0 + 5)
    step_raw = thor_log.gyro[after, 0].mean() - thor_log.gyro[before, 0].mean()
    step_logged = logged.gyro[after, 0].mean() - logged.gyro[before, 0].mean()
    assert abs(step_logged) > 0.008 and abs(step_raw) < 0.3 * abs(step_logged)
    np.testing.assert_array_equal(logged.gyro[before], thor_log.gyro[before])
    with pytest.raises(LogError, match="imu="):
        read_thor(THOR, imu="corrected")


def test_thor_magnetometer_axes_give_a_constant_dip(thor_log):
    # Reference-free check of the magnetometer mapping: after a sphere fit (hard iron), the angle
    # between field and gravity is constant in steady flight and on the ground, near the WMM dip.
    from mpo_ahrs.magcal import fit_ellipsoid

    cal = fit_ellipsoid(thor_log["mag"].data, "eye", min_coverage=0.05)  # a flight covers a band
    m = cal.apply(thor_log["mag"].data)
    f = thor_log.accel
    steady = (np.abs(np.linalg.norm(f, axis=1) - G) < 0.3) & (np.linalg.norm(thor_log.gyro, axis=1) < 0.05)
    cosang = np.einsum("ij,ij->i", m[steady], -f[steady]) / np.linalg.norm(m[steady], axis=1) / np.linalg.norm(
        f[steady], axis=1)
    dip = 90.0 - np.degrees(np.arccos(cosang))
    assert np.mean(dip) == pytest.approx(69.6, abs=4.0) and np.std(dip) < 5.0


def test_thor_airborne_span(thor_log):
    t0, t1 = thor_log.meta["airborne_span_s"]
    assert 209 < t0 < 214 and 575 < t1 < 580
    air = read_thor(THOR, airborne_only=True)
    for s in air.streams.values():
        assert s.t[0] >= t0 and s.t[-1] <= t1
    # Airborne: the aircraft moves fast at every fix in the middle of the span.
    gps = air["gps"]
    assert np.hypot(gps.column("vel_n"), gps.column("vel_e"))[5:-5].min() > 5
    with pytest.raises(LogError, match="no airborne part"):
        read_thor(THOR, airborne_only=True, airborne_speed_mps=100.0)


def write_thor_like(path: Path, n: int = 500, drop: tuple[str, ...] = (),
                    **fields: np.ndarray) -> dict[str, np.ndarray]:
    """A small UMN-layout MAT file (savemat), with ``fields`` overriding the defaults."""
    rng = np.random.default_rng(3)
    t = 0.02 * np.arange(1, n + 1)
    fd = {k: rng.normal(size=n) * 0.01 for k in ("p", "q", "r", "ax", "ay", "hx", "hy", "hz", "vn", "ve", "vd")}
    fd.update(time=t, az=np.full(n, -9.81), lat=np.full(n, 45.0), lon=np.full(n, -93.0), alt=np.full(n, 250.0),
              GPS_TOW=np.floor(t) + 1000.0, phi=np.full(n, 0.1), theta=np.full(n, -0.2), psi=np.full(n, 3.0),
              navValid=np.zeros(n), imuStatus=np.full(n, 3.0))
    fd.update(fields)
    for k in drop:
        fd.pop(k)
    scipy.io.savemat(path, {"flight_data": fd})
    return fd


def test_thor_synthetic_file_and_missing_fields(tmp_path):
    p = tmp_path / "flight.mat"
    nav = np.zeros(500)
    nav[:10] = nav[480:] = 1  # not yet initialised; then a GPS outage until the end
    fd = write_thor_like(p, navValid=nav)
    log = read_foreign(p)
    assert len(log["gps"]) == len(np.unique(fd["GPS_TOW"]))
    np.testing.assert_allclose(log["ref"].data[0], euler_to_quat(0.1, -0.2, 3.0))
    assert log["ref"].t[0] == fd["time"][10] and len(log["ref"]) == 490
    assert log.meta["ref_coasting_spans_s"] == [[fd["time"][480], fd["time"][499]]]
    missing = tmp_path / "nop.mat"
    write_thor_like(missing, drop=("p",))
    with pytest.raises(LogError, match="nop.mat: flight_data lacks required field.*p"):
        read_thor(missing)
    other = tmp_path / "other.mat"
    scipy.io.savemat(other, {"x": np.ones(3)})
    with pytest.raises(LogError, match="unknown log format"):
        read_foreign(other)
    with pytest.raises(LogError, match="no struct 'flight_data'"):
        read_thor(other)


# --------------------------------------------------------------------------------------- x-io

def test_xio_units_axes_and_held_magnetometer():
    raw = np.loadtxt(XIO, delimiter=",", skiprows=1)
    log = read_xio_csv(XIO)
    imu = log["imu"]
    np.testing.assert_allclose(imu.t, raw[:, 0])
    # FLU -> FRD: (x, −y, −z), deg/s -> rad/s, g -> m/s^2.
    np.testing.assert_allclose(imu.data[:, 1], -np.radians(raw[:, 2]))
    np.testing.assert_allclose(imu.data[:, 5], -9.80665 * raw[:, 6])
    np.testing.assert_allclose(imu.data[:, 3], 9.80665 * raw[:, 4])
    mag = log["mag"]
    changes = np.r_[True, np.any(np.diff(raw[:, 7:10], axis=0) != 0, axis=1)]
    assert len(mag) == changes.sum() < len(raw) / 3
    np.testing.assert_allclose(mag.data[:, 2], -raw[changes, 9])
    assert len(read_xio_csv(XIO, hold_mag=False)["mag"]) == len(raw)
    # Lying still at the start: specific force (0, 0, −g) in FRD, and the field points down
    # (positive z in FRD, level) as it does in the northern hemisphere.
    still = imu.t < 1.0
    f = imu.data[still, 3:6].mean(axis=0)
    assert f[2] == pytest.approx(-9.8, abs=0.15) and np.hypot(f[0], f[1]) < 0.5
    assert mag.data[mag.t < 1.0, 2].mean() > 20


def test_xio_bad_rows_clock_jumps_duplicates(tmp_path):
    lines = XIO.read_text().splitlines()
    bad = tmp_path / "bad.csv"
    bad.write_text("\n".join(lines[:50] + ["0.5,1,2"] + lines[50:60]) + "\n")
    with pytest.raises(LogError, match="bad.csv: bad data row"):
        read_xio_csv(bad)
    back = tmp_path / "back.csv"
    rows = lines[1:40]
    back.write_text("\n".join([lines[0]] + rows[:20] + rows[5:10] + rows[20:]) + "\n")
    with pytest.raises(LogError, match=r"back.csv: stream 'imu'.*sample 20.*clock jump backwards"):
        read_xio_csv(back)
    dup = tmp_path / "dup.csv"
    dup.write_text("\n".join([lines[0]] + rows[:10] + rows[9:]) + "\n")
    with pytest.warns(DuplicateSamplesWarning, match="dup.csv: stream 'imu'.*1 exact duplicate"):
        log = read_xio_csv(dup)
    assert len(log["imu"]) == len(rows) and log.meta["duplicates_dropped"]["imu"] == 1
    cut = tmp_path / "cut.csv"
    cut.write_text("\n".join(lines[:30]) + "\n" + lines[30][:-3])
    with pytest.raises(LogError, match="cut.csv: truncated: the last row"):
        read_xio_csv(cut)
    assert len(read_xio_csv(cut, salvage=True)["imu"]) == 29
    header_only = tmp_path / "h.csv"
    header_only.write_text(lines[0] + "\n")
    with pytest.raises(LogError, match="no data rows"):
        read_xio_csv(header_only)


# -------------------------------------------------------------------------------------- BROAD

@pytest.fixture(scope="module")
def broad_trial():
    return read_broad_trial(BROAD_TRIAL)


def test_broad_reference_converted_to_ned(broad_trial):
    log = broad_trial.log
    with h5py.File(BROAD_TRIAL, "r") as f:
        q_enu = f["opt_quat"][()]
        n = len(f["imu_gyr"])
        np.testing.assert_allclose(log.gyro, f["imu_gyr"][()])
    valid = np.all(np.isfinite(q_enu), axis=1)
    assert broad_trial.ref_valid.sum() == valid.sum() == len(log["ref"]) and 0 < (~valid).sum()
    assert len(broad_trial.movement) == n == len(log["imu"])
    q = log["ref"].data
    np.testing.assert_allclose(np.linalg.norm(q, axis=1), 1.0, atol=1e-9)
    # A body vector in NED is the ENU one with north/east swapped and up negated.
    v = np.array([0.3, -0.5, 0.8])
    v_enu = quat_rotate(q_enu[valid], v)
    np.testing.assert_allclose(quat_rotate(q, v), np.c_[v_enu[:, 1], v_enu[:, 0], -v_enu[:, 2]], atol=1e-9)
    assert broad_trial.sampling_rate == pytest.approx(285.714, rel=1e-4)
    assert "rotation" in broad_trial.groups


def test_broad_accelerometer_is_specific_force_and_field_points_down(broad_trial):
    # BROAD's accelerometer reads +g on the up axis at rest: specific force, the project's
    # convention, so with the converted reference it becomes (0, 0, −g) in NED.
    log = broad_trial.log
    assert_tilt_agrees(log, max_deg=2.0)
    valid = broad_trial.ref_valid
    m_ned = quat_rotate(log["ref"].data, log["mag"].data[valid])
    incl = np.degrees(np.arctan2(m_ned[:, 2], np.hypot(m_ned[:, 0], m_ned[:, 1])))
    assert 60 < np.median(incl) < 75  # Berlin: about 68° down


def broad_arrays(n: int = 400) -> dict[str, np.ndarray]:
    with h5py.File(BROAD_TRIAL, "r") as f:
        d = {k: f[k][1000:1000 + n] for k in ("imu_gyr", "imu_acc", "imu_mag", "opt_quat", "opt_pos", "movement")}
    d["opt_quat"][:7] = np.nan
    return d


def test_broad_mat_v5_and_v73_read_like_hdf5(tmp_path):
    d = broad_arrays()
    h5 = tmp_path / "01_undisturbed_slow_rotation_A.hdf5"
    with h5py.File(h5, "w") as f:
        for k, v in d.items():
            f[k] = v
        f.attrs["sampling_rate"] = 285.0
    m5 = tmp_path / "m5.mat"
    scipy.io.savemat(m5, {**d, "sampling_rate": 285.0})
    m73 = tmp_path / "m73.mat"
    with h5py.File(m73, "w", userblock_size=512) as f:
        for k, v in d.items():
            f[k] = np.asarray(v).T if v.ndim == 2 else v[None, :].astype(np.uint8)  # MATLAB column-major
        f["sampling_rate"] = np.array([[285.0]])
    with open(m73, "r+b") as f:
        f.write(b"MATLAB 7.3 MAT-file, Platform: GLNXA64".ljust(128, b" "))
    ref = read_broad_trial(h5)
    for p in (m5, m73):
        assert detect_format(p) == "broad"
        tr = read_broad_trial(p)
        for kind in ("imu", "mag", "ref"):
            np.testing.assert_allclose(tr.log[kind].data, ref.log[kind].data)
            np.testing.assert_allclose(tr.log[kind].t, ref.log[kind].t)
        np.testing.assert_array_equal(tr.movement, d["movement"])
        np.testing.assert_array_equal(tr.ref_valid, np.all(np.isfinite(d["opt_quat"]), axis=1))
        assert not tr.ref_valid[:7].any()
    # trials.json is looked up beside the file: none in tmp_path.
    assert ref.groups == [] and ref.log.meta["trial"] == "01_undisturbed_slow_rotation_A"
    tj = read_broad_trial(h5, trials_json=BROAD_DIR / "trials.json")
    assert "slow" in tj.groups
    del d["imu_acc"]
    bad = tmp_path / "bad.mat"
    scipy.io.savemat(bad, {**d, "sampling_rate": 285.0})
    with pytest.raises(LogError, match="bad.mat: BROAD trial lacks 'imu_acc'"):
        read_broad_trial(bad)


def test_list_broad_trials(tmp_path):
    present = list_broad_trials(BROAD_DIR)
    known = set(json.loads((BROAD_DIR / "trials.json").read_text())["trials"])
    assert len(present) == 22 and {p.stem for p in present} <= known
    assert present == sorted(present)
    (tmp_path / "trials.json").write_text(json.dumps({"trials": {"a": {}, "b": {}}}))
    for name in ("a.mat", "a.hdf5", "b.mat", "c.hdf5"):
        (tmp_path / name).write_bytes(b"x")
    assert [p.name for p in list_broad_trials(tmp_path)] == ["a.hdf5", "b.mat"]


# ------------------------------------------------------------------------- dispatch & robustness

def test_real_files_pass_the_project_validation():
    from mpo_ahrs.validate import validate_log

    for p in (SAMPLE, SITL, THOR, XIO, *list_broad_trials(BROAD_DIR)[:3]):
        validate_log(read_foreign(p), str(p))


@pytest.mark.parametrize("path,fmt", [(SAMPLE, "px4_ulog"), (THOR, "umn_thor"), (XIO, "xio_csv"),
                                      (BROAD_TRIAL, "broad")])
def test_detect_real_files(path, fmt):
    assert detect_format(path) == fmt


def test_read_foreign_errors(tmp_path):
    empty = tmp_path / "empty.ulg"
    empty.write_bytes(b"")
    with pytest.raises(LogError, match="empty.ulg: the file is empty"):
        read_foreign(empty)
    with pytest.raises(LogError, match="nope.bin: no such file"):
        read_foreign(tmp_path / "nope.bin")
    text = tmp_path / "notes.txt"
    text.write_text("hello\n")
    with pytest.raises(LogError, match="notes.txt: unknown log format.*supported: px4_ulog"):
        read_foreign(text)
    with pytest.raises(LogError, match="unknown format 'foo'"):
        read_foreign(SAMPLE, format="foo")
    with pytest.raises(TypeError, match="unknown option.*airborne_only"):
        read_foreign(SAMPLE, airborne_only=True)
    assert set(FORMATS) >= {"px4_ulog", "umn_thor", "xio_csv", "broad"}


@pytest.mark.parametrize("src", [SITL, THOR, XIO, BROAD_TRIAL], ids=lambda p: p.suffix)
def test_truncated_and_corrupted_copies(tmp_path, src):
    raw = src.read_bytes()
    cut = tmp_path / f"cut{src.suffix}"
    # Cut mid-row or mid-message (not on a record boundary, where a shorter file is still valid).
    cut.write_bytes(raw[: len(raw) // 2 + 3])
    with pytest.raises(LogError, match="cut"):
        read_foreign(cut)
    garbled = tmp_path / f"garbled{src.suffix}"
    b = bytearray(raw)
    b[len(b) // 3: len(b) // 3 + 2000] = bytes(range(256)) * 7 + bytes(208)
    garbled.write_bytes(bytes(b))
    with pytest.raises(LogError, match="garbled"):
        read_foreign(garbled)


@pytest.fixture(scope="module")
def fuzz_seeds(tmp_path_factory) -> list[Path]:
    """Small valid files of each format, so that a fuzz iteration takes milliseconds."""
    d = tmp_path_factory.mktemp("seeds")
    ulg = d / "small.ulg"
    rewrite_ulog(SITL, ulg, {"sensor_combined", "vehicle_magnetometer", "vehicle_gps_position",
                             "vehicle_attitude"})
    mat = d / "thor.mat"
    write_thor_like(mat, n=300)
    csv = d / "xio.csv"
    csv.write_text("\n".join(XIO.read_text().splitlines()[:400]) + "\n")
    h5 = d / "broad.hdf5"
    with h5py.File(h5, "w") as f:
        for k, v in broad_arrays(300).items():
            f[k] = v
        f.attrs["sampling_rate"] = 285.0
    nmea = d / "gps.nmea"
    nmea.write_text("\n".join(nmea_fixes(dt.datetime(2022, 1, 1, tzinfo=dt.UTC), 20)) + "\n")
    bin_ = d / "flight.bin"
    write_dataflash(bin_)
    seeds = [ulg, mat, csv, h5, nmea, bin_]
    for p in seeds:
        read_foreign(p)  # the seeds themselves are valid
    return seeds


def test_fuzz_bounded(tmp_path, fuzz_seeds):
    """Random byte flips and truncations: a reader either succeeds or raises LogError, promptly."""
    rng = np.random.default_rng(20240601)
    outcomes = {"ok": 0, "LogError": 0}
    start = time.perf_counter()
    for i in range(72):
        seed = fuzz_seeds[i % len(fuzz_seeds)]
        b = np.frombuffer(seed.read_bytes(), np.uint8).copy()
        if rng.random() < 0.3:
            b = b[: rng.integers(1, len(b))]
        else:
            k = int(rng.integers(1, 40))
            b[rng.integers(0, len(b), k)] = rng.integers(0, 256, k)
        p = tmp_path / f"fuzz{i}{seed.suffix}"
        b.tofile(p)
        t0 = time.perf_counter()
        try:
            read_foreign(p)
            outcomes["ok"] += 1
        except LogError:
            outcomes["LogError"] += 1
        assert time.perf_counter() - t0 < 2.0, f"slow on {p}"
    assert outcomes["LogError"] > 10  # the fuzzer does break files
    assert time.perf_counter() - start < 20


@pytest.mark.parametrize("path,limit", [(SAMPLE, 2.0), (THOR, 2.0)])
def test_readers_are_fast(tmp_path, path, limit):
    # Warm the imports on a small file of the same format (not this one: no cache may help).
    small = tmp_path / f"small{path.suffix}"
    if path.suffix == ".mat":
        write_thor_like(small)
    else:
        rewrite_ulog(SITL, small, {"sensor_combined"})
    read_foreign(small)
    t0 = time.perf_counter()
    read_foreign(path)
    assert time.perf_counter() - t0 < limit


# --------------------------------------------------------------------------------------- NMEA

def nmea_fixes(start: dt.datetime, n: int, speed: float = 10.0, course_deg: float = 90.0,
               gga: bool = True, rmc: bool = True, vtg: bool = True) -> list[str]:
    """Sentences written with pynmea2 for a straight run at constant speed and course."""
    import pynmea2

    def ddmm(x: float, pos: str, neg: str, w: int) -> tuple[str, str]:
        a = abs(x)
        return f"{int(a):0{w}d}{(a - int(a)) * 60:09.6f}", pos if x >= 0 else neg

    out = []
    for k in range(n):
        t = start + dt.timedelta(seconds=k)
        lat, lon = 52.5 + 1e-5 * k, 13.3 + 2e-5 * k
        la, ns = ddmm(lat, "N", "S", 2)
        lo, ew = ddmm(lon, "E", "W", 3)
        hms = t.strftime("%H%M%S.00")
        if gga:
            out.append(str(pynmea2.GGA("GP", "GGA", (hms, la, ns, lo, ew, "1", "08", "0.9",
                                                     f"{40 + k:.1f}", "M", "46.9", "M", "", ""))))
        if rmc:
            out.append(str(pynmea2.RMC("GN", "RMC", (hms, "A", la, ns, lo, ew, f"{speed / 0.514444444:.4f}",
                                                     f"{course_deg:.2f}", t.strftime("%d%m%y"), "", ""))))
        if vtg:
            out.append(str(pynmea2.VTG("GP", "VTG", (f"{course_deg:.2f}", "T", "", "M",
                                                     f"{speed / 0.514444444:.4f}", "N",
                                                     f"{speed * 3.6:.4f}", "K"))))
    return out


def test_nmea_fixes_units_and_times_across_midnight(tmp_path):
    start = dt.datetime(2021, 12, 31, 23, 59, 57, tzinfo=dt.UTC)
    p = tmp_path / "gps.nmea"
    p.write_text("\r\n".join(nmea_fixes(start, 6, course_deg=30.0)) + "\r\n")
    assert detect_format(p) == "nmea"
    gps = read_foreign(p)["gps"]
    expected_t = [(start + dt.timedelta(seconds=k)).timestamp() for k in range(6)]
    np.testing.assert_allclose(gps.t, expected_t)
    np.testing.assert_allclose(gps.column("lat"), 52.5 + 1e-5 * np.arange(6), atol=1e-8)
    np.testing.assert_allclose(gps.column("lon"), 13.3 + 2e-5 * np.arange(6), atol=1e-8)
    np.testing.assert_allclose(gps.column("alt"), 40 + np.arange(6))
    np.testing.assert_allclose(gps.column("vel_n"), 10 * np.cos(np.radians(30)), atol=1e-4)
    np.testing.assert_allclose(gps.column("vel_e"), 10 * np.sin(np.radians(30)), atol=1e-4)
    # Without RMC there is no date: seconds of the day, continuing past midnight.
    undated = tmp_path / "undated.nmea"
    undated.write_text("\n".join(nmea_fixes(start, 6, rmc=False)) + "\n")
    log = read_nmea(undated)
    np.testing.assert_allclose(log["gps"].t, 86397 + np.arange(6))
    np.testing.assert_allclose(log["gps"].column("vel_e"), 10, atol=1e-4)
    assert log.meta["time_base"] == "UTC seconds of day"


def test_nmea_position_only_receiver_gets_velocity_from_positions(tmp_path):
    """GGA only (a USB puck without RMC/VTG): every fix kept, velocity from the positions."""
    from mpo_ahrs.sim.geodesy import lla_to_ned

    start = dt.datetime(2022, 5, 1, 12, 0, 0, tzinfo=dt.UTC)
    p = tmp_path / "gga.nmea"
    p.write_text("\n".join(nmea_fixes(start, 8, rmc=False, vtg=False)) + "\n")
    log = read_nmea(p)
    gps = log["gps"]
    assert len(gps) == 8 and "8 of 8 fixes without speed and course" in log.meta["gps_velocity"]
    lla = gps.data[:, :3]
    for k in range(1, 7):  # the chord through the neighbours on the tangent plane at fix k
        expected = (lla_to_ned(lla[k + 1: k + 2], tuple(lla[k])) - lla_to_ned(lla[k - 1: k], tuple(lla[k]))) / 2.0
        np.testing.assert_allclose(gps.data[k, 3:], expected[0], rtol=1e-6, atol=1e-9)
    np.testing.assert_allclose(gps.column("vel_d"), -1.0, atol=1e-9)  # the GGA altitude climbs 1 m/s


def test_nmea_invalid_fixes_checksums_and_no_fix(tmp_path):
    start = dt.datetime(2022, 5, 1, 12, 0, 0, tzinfo=dt.UTC)
    lines = nmea_fixes(start, 10, vtg=False)
    # Epoch 3 invalid in both sentences (GGA quality 0, RMC status V).
    from pynmea2 import NMEASentence

    def edited(line: str, old: str, new: str) -> str:
        body = line[1:].split("*")[0].replace(old, new)
        return f"${body}*{NMEASentence.checksum(body):02X}"  # a valid checksum again

    lines[6] = edited(lines[6], ",1,08,", ",0,08,")
    lines[7] = edited(lines[7], ",A,", ",V,")
    p = tmp_path / "a.nmea"
    p.write_text("\n".join(lines) + "\n")
    gps = read_nmea(p)["gps"]
    assert len(gps) == 9 and 3 not in np.round(gps.t - start.timestamp())
    lines[10] = lines[10].replace("5", "6", 1)  # a corrupted character: checksum fails
    p.write_text("\n".join(lines) + "\n")
    with pytest.raises(LogError, match=r"a.nmea: corrupted: 1 of 20 sentences fail their checksum "
                                       r"\(first at line 11\)"):
        read_nmea(p)
    assert read_nmea(p, max_bad_fraction=0.1).meta["nmea_bad_sentences"] == 1
    gsv = tmp_path / "gsv.nmea"
    gsv.write_text("$GPGSV,3,1,11,03,03,111,00,04,15,270,00,06,01,010,00,13,06,292,00*74\n" * 3)
    with pytest.raises(LogError, match="no RMC, GGA or VTG sentence"):
        read_nmea(gsv)


# --------------------------------------------------------------------------------- mapped CSV

def test_axis_map_accepts_exactly_the_24_rotations():
    from itertools import permutations, product

    from mpo_ahrs.readers._common import axis_map

    np.testing.assert_array_equal(axis_map("FLU"), np.diag([1.0, -1.0, -1.0]))
    np.testing.assert_array_equal(axis_map("frd"), np.eye(3))
    ok = 0
    for perm in permutations(range(3)):
        for signs in product((0, 1), repeat=3):
            code = "".join(("FRD"[a], "BLU"[a])[s] for a, s in zip(perm, signs, strict=True))
            try:
                m = axis_map(code)
            except LogError:
                continue
            ok += 1
            np.testing.assert_allclose(m @ m.T, np.eye(3))
    assert ok == 24
    with pytest.raises(LogError, match="right-handed"):
        axis_map("FRU")
    with pytest.raises(LogError, match="three letters"):
        axis_map("XYZ")


def write_mapped(tmp_path: Path, n: int = 60) -> tuple[Path, dict[str, np.ndarray]]:
    """A FLU sensor in deg/s, g and gauss with a sensor-to-ENU reference, written from an FRD
    truth: body attitude q_b^n, f_b = C_n^b (0, 0, −g), m_b = C_n^b m_n."""
    from mpo_ahrs.readers._common import axis_map
    from mpo_ahrs.rotations import dcm_to_quat, quat_conj, quat_multiply, quat_to_dcm

    rng = np.random.default_rng(11)
    q_bn = euler_to_quat(rng.uniform(-1, 1, n), rng.uniform(-0.7, 0.7, n), rng.uniform(-3, 3, n))
    c_nb = np.transpose(quat_to_dcm(q_bn), (0, 2, 1))
    f_b = c_nb @ np.array([0.0, 0.0, -9.80665])
    m_b = c_nb @ np.array([20.0, 1.0, 45.0])
    w_b = rng.normal(size=(n, 3))
    M = axis_map("FLU")  # v_b = M v_s

    def to_s(v: np.ndarray) -> np.ndarray:
        return v @ M  # v_s = M^T v_b, row-wise

    q_enu_ned = quat_conj(np.array([0.0, np.sqrt(0.5), np.sqrt(0.5), 0.0]))
    q_s_enu = quat_multiply(quat_multiply(q_enu_ned, q_bn), dcm_to_quat(M))
    t_ms = 10.0 * np.arange(n) + 5000
    cols = {"t_ms": t_ms, **dict(zip(("gx", "gy", "gz"), np.degrees(to_s(w_b)).T, strict=True)),
            **dict(zip(("ax", "ay", "az"), (to_s(f_b) / 9.80665).T, strict=True)),
            **dict(zip(("mx", "my", "mz"), (to_s(m_b) / 100.0).T, strict=True)),
            **dict(zip(("qw", "qx", "qy", "qz"), q_s_enu.T, strict=True))}
    lines = [",".join(cols)]
    for i in range(n):
        cells = [repr(float(v[i])) for v in cols.values()]
        if i % 3:  # the magnetometer logs every third row only
            cells[7:10] = ["", "", ""]
        lines.append(",".join(cells))
    p = tmp_path / "data.csv"
    p.write_text("\n".join(lines) + "\n")
    (tmp_path / "data.mapping.toml").write_text(
        'time = "t_ms"\ntime_unit = "ms"\naxes = "FLU"\n'
        '[imu]\ngyro = ["gx", "gy", "gz"]\ngyro_unit = "deg/s"\naccel = ["ax", "ay", "az"]\naccel_unit = "g"\n'
        '[mag]\ncolumns = ["mx", "my", "mz"]\nunit = "gauss"\n'
        '[ref]\nquaternion = ["qw", "qx", "qy", "qz"]\nframe = "ENU"\n')
    return p, {"t": t_ms / 1000, "q": q_bn, "f": f_b, "m": m_b, "w": w_b}


def test_mapped_csv_units_axes_frames(tmp_path):
    p, truth = write_mapped(tmp_path)
    assert detect_format(p) == "csv_mapped"
    log = read_foreign(p)
    np.testing.assert_allclose(log.t_imu, truth["t"])
    np.testing.assert_allclose(log.gyro, truth["w"], atol=1e-12)
    np.testing.assert_allclose(log.accel, truth["f"], atol=1e-12)
    assert len(log["mag"]) == 20
    np.testing.assert_allclose(log["mag"].data, truth["m"][::3], atol=1e-10)
    q = log["ref"].data
    sign = np.sign(np.sum(q * truth["q"], axis=1, keepdims=True))
    np.testing.assert_allclose(q, sign * truth["q"], atol=1e-12)


def test_mapped_csv_errors(tmp_path):
    p, _ = write_mapped(tmp_path)
    with pytest.raises(LogError, match=r"data.csv: line 1: no column 'nope'"):
        read_mapped_csv(p, mapping={"time": "nope", "imu": {"gyro": ["gx", "gy", "gz"], "accel": ["ax", "ay", "az"]}})
    with pytest.raises(LogError, match="gyro_unit = 'furlong/s': one of rad/s, deg/s"):
        read_mapped_csv(p, mapping={"time": "t_ms", "imu": {"gyro": ["gx", "gy", "gz"], "gyro_unit": "furlong/s",
                                                            "accel": ["ax", "ay", "az"]}})
    lines = p.read_text().splitlines()
    cells = lines[4].split(",")  # file line 5: data row 3, a magnetometer row
    cells[8] = ""
    lines[4] = ",".join(cells)
    p.write_text("\n".join(lines) + "\n")
    with pytest.raises(LogError, match=r"data.csv line 5, column 'my': stream 'mag' is incomplete"):
        read_foreign(p)
    bare = tmp_path / "bare.csv"
    bare.write_text("a,b\n1,2\n")
    with pytest.raises(LogError, match="no mapping given"):
        read_mapped_csv(bare)


# ------------------------------------------------------------------------- ArduPilot DataFlash

#: DataFlash layouts of each firmware generation: message -> (format, columns). Old PARM and MSG
#: have no time field; instances are separate types (IMU2...) before the ``I`` field of 4.1.
DATAFLASH_LAYOUTS = {
    "3.2": {"PARM": ("Nf", "Name,Value"), "MSG": ("Z", "Message"),
            "IMU": ("Iffffff", "TimeMS,GyrX,GyrY,GyrZ,AccX,AccY,AccZ"),
            "IMU2": ("Iffffff", "TimeMS,GyrX,GyrY,GyrZ,AccX,AccY,AccZ"),
            "MAG": ("Ihhhhhh", "TimeMS,MagX,MagY,MagZ,OfsX,OfsY,OfsZ"),
            "GPS": ("BIHBcLLeeEefI", "Status,TimeMS,Week,NSats,HDop,Lat,Lng,RelAlt,Alt,Spd,GCrs,VZ,T"),
            "ATT": ("IccccCC", "TimeMS,DesRoll,Roll,DesPitch,Pitch,DesYaw,Yaw")},
    "3.3": {"PARM": ("QNf", "TimeUS,Name,Value"), "MSG": ("QZ", "TimeUS,Message"),
            "IMU": ("Qffffff", "TimeUS,GyrX,GyrY,GyrZ,AccX,AccY,AccZ"),
            "IMU2": ("Qffffff", "TimeUS,GyrX,GyrY,GyrZ,AccX,AccY,AccZ"),
            "MAG": ("Qhhh", "TimeUS,MagX,MagY,MagZ"),
            "GPS": ("QBIHBcLLeeEefB", "TimeUS,Status,GMS,GWk,NSats,HDop,Lat,Lng,RAlt,Alt,Spd,GCrs,VZ,U"),
            "ATT": ("QccccCC", "TimeUS,DesRoll,Roll,DesPitch,Pitch,DesYaw,Yaw")},
    "3.5": {"PARM": ("QNf", "TimeUS,Name,Value"), "MSG": ("QZ", "TimeUS,Message"),
            "IMU": ("QffffffIIf", "TimeUS,GyrX,GyrY,GyrZ,AccX,AccY,AccZ,ErrG,ErrA,Temp"),
            "IMU2": ("QffffffIIf", "TimeUS,GyrX,GyrY,GyrZ,AccX,AccY,AccZ,ErrG,ErrA,Temp"),
            "MAG": ("Qhhhhhh", "TimeUS,MagX,MagY,MagZ,OfsX,OfsY,OfsZ"),
            "GPS": ("QBIHBcLLeEefB", "TimeUS,Status,GMS,GWk,NSats,HDop,Lat,Lng,Alt,Spd,GCrs,VZ,U"),
            "ATT": ("QccccCCCC", "TimeUS,DesRoll,Roll,DesPitch,Pitch,DesYaw,Yaw,ErrRP,ErrYaw")},
    "4.0": {"PARM": ("QNf", "TimeUS,Name,Value"), "MSG": ("QZ", "TimeUS,Message"),
            "IMU": ("QffffffIIfBBHH", "TimeUS,GyrX,GyrY,GyrZ,AccX,AccY,AccZ,EG,EA,T,GH,AH,GHz,AHz"),
            "IMU2": ("QffffffIIfBBHH", "TimeUS,GyrX,GyrY,GyrZ,AccX,AccY,AccZ,EG,EA,T,GH,AH,GHz,AHz"),
            "MAG": ("QhhhhhhhhhBI", "TimeUS,MagX,MagY,MagZ,OfsX,OfsY,OfsZ,MOX,MOY,MOZ,Health,S"),
            "GPS": ("QBIHBcLLeffffB", "TimeUS,Status,GMS,GWk,NSats,HDp,Lat,Lng,Alt,Spd,GCrs,VZ,Yaw,U"),
            "ATT": ("QccccCCCCB", "TimeUS,DesRoll,Roll,DesPitch,Pitch,DesYaw,Yaw,ErrRP,ErrYaw,AEKF")},
    "4.1": {"PARM": ("QNf", "TimeUS,Name,Value"), "MSG": ("QZ", "TimeUS,Message"),
            "IMU": ("QBffffff", "TimeUS,I,GyrX,GyrY,GyrZ,AccX,AccY,AccZ"),
            "MAG": ("QBhhh", "TimeUS,I,MagX,MagY,MagZ"),
            "GPS": ("QBBIBcLLefff", "TimeUS,I,Status,GMS,NSats,HDop,Lat,Lng,Alt,Spd,GCrs,VZ"),
            "ATT": ("QccccCC", "TimeUS,DesRoll,Roll,DesPitch,Pitch,DesYaw,Yaw")},
}


def write_dataflash(path: Path, *, with_imu: bool = True, layout: str = "4.1", zero_mag: int = 0,
                    duplicate_imu: tuple[int, ...] = ()) -> None:
    """A DataFlash log in a firmware generation's ``layout``, packed with pymavlink's own format
    table (struct codes and scale factors; FMT messages first). 200 Hz, two IMUs, a 50 Hz
    magnetometer, ATT at 25 Hz, a 5 Hz GPS logged at 10 Hz (every fix twice). ``zero_mag``: every
    n-th magnetometer sample is (0, 0, 0) (1: all). ``duplicate_imu``: the samples whose IMU
    messages are logged twice in a row."""
    import struct

    from pymavlink.DFReader import FORMAT_TO_STRUCT

    fmts = DATAFLASH_LAYOUTS[layout]
    ids = {name: 10 + i for i, name in enumerate(fmts)}
    packers = {k: struct.Struct("<" + "".join(FORMAT_TO_STRUCT[c][0] for c in f)) for k, (f, _) in fmts.items()}
    out = bytearray()

    def raw(code: str, value):
        scale = FORMAT_TO_STRUCT[code][1]
        if isinstance(value, bytes):
            return value
        return int(round(value / scale)) if scale else (value if code in "fdg" else int(round(value)))

    def msg(name: str, t: float = 0.0, **values) -> None:
        if name not in fmts:
            return
        f, cols = fmts[name]
        values = {"TimeUS": t * 1e6, "TimeMS": t * 1e3, "T": t * 1e3, **values}
        row = [raw(c, values.get(col, 0)) for c, col in zip(f, cols.split(","), strict=True)]
        out.extend(b"\xa3\x95" + bytes([ids[name]]) + packers[name].pack(*row))

    fmt_packer = struct.Struct("<BB4s16s64s")
    out.extend(b"\xa3\x95\x80" + fmt_packer.pack(128, 3 + fmt_packer.size, b"FMT", b"BBnNZ",
                                               b"Type,Length,Name,Format,Columns"))
    for name, (f, cols) in fmts.items():
        out.extend(b"\xa3\x95\x80" + fmt_packer.pack(ids[name], 3 + packers[name].size, name.encode(),
                                                   f.encode(), cols.encode()))
    msg("PARM", Name=b"COMPASS_DEC", Value=0.05)
    msg("MSG", Message=b"ArduPlane V4.5.0 (abcdef12)")
    for k in range(400):
        t = 1.0 + 0.005 * k
        if with_imu:
            for inst in (0, 1):
                imu = dict(GyrX=0.01 * inst, GyrY=0.02, GyrZ=0.03 + 1e-4 * k, AccX=0.1, AccY=-0.2, AccZ=-9.8)
                for _ in range(2 if k in duplicate_imu else 1):
                    if "I" in fmts["IMU"][1]:
                        msg("IMU", t, I=inst, **imu)
                    else:
                        msg("IMU2" if inst else "IMU", t, **imu)
        if k % 4 == 0:
            field = (0, 0, 0) if zero_mag and (k // 4) % zero_mag == 0 else (200, -50, 430)
            msg("MAG", t + 0.001, I=0, MagX=field[0], MagY=field[1], MagZ=field[2])
        if k % 8 == 0:
            msg("ATT", t + 0.002, Roll=10.0, Pitch=-5.0, Yaw=350.0)
        if k % 20 == 0:  # 10 Hz logging of a 5 Hz receiver: every fix logged twice
            tow = 200 * (k // 40)
            msg("GPS", t + 0.003, I=0, Status=3, GMS=tow, TimeMS=tow, Week=2000, GWk=2000, NSats=9, HDop=0.9,
                HDp=0.9, Lat=52.5 + 1e-7 * k, Lng=13.3, Alt=40.0, RelAlt=40.0, RAlt=40.0, Spd=10.0, GCrs=30.0,
                VZ=-0.5)
    path.write_bytes(bytes(out))


def test_dataflash_synthetic(tmp_path):
    p = tmp_path / "flight.bin"
    write_dataflash(p)
    assert detect_format(p) == "ardupilot_dataflash"
    log = read_foreign(p)
    imu = log["imu"]
    assert len(imu) == 400 and log.meta["instances"]["IMU"] == 0
    np.testing.assert_allclose(imu.t, 1.0 + 0.005 * np.arange(400))
    np.testing.assert_allclose(imu.data[:, 2], 0.03 + 1e-4 * np.arange(400), rtol=1e-6)
    np.testing.assert_allclose(imu.data[0, 3:], [0.1, -0.2, -9.8], rtol=1e-6)
    np.testing.assert_allclose(log["mag"].data[0], [20.0, -5.0, 43.0])  # milligauss -> uT
    gps = log["gps"]
    assert len(gps) == 10  # twenty GPS messages, ten fixes
    np.testing.assert_allclose(gps.column("lat")[0], 52.5)
    np.testing.assert_allclose(gps.column("alt"), 40.0)
    np.testing.assert_allclose(gps.column("vel_n"), 10 * np.cos(np.radians(30)), rtol=1e-6)
    np.testing.assert_allclose(gps.column("vel_d"), -0.5)
    np.testing.assert_allclose(log["ref"].data[0], euler_to_quat(*np.radians([10.0, -5.0, 350.0])), atol=1e-9)
    assert log.meta["vehicle"] == "flight" and log.meta["declination_deg"] == pytest.approx(np.degrees(0.05))
    second = read_dataflash(p, instances={"IMU": 1})
    np.testing.assert_allclose(second["imu"].data[:, 0], 0.01, rtol=1e-6)
    with pytest.raises(LogError, match=r"IMU has no instance 4; it has \[0, 1\]"):
        read_dataflash(p, instances={"IMU": 4})
    noimu = tmp_path / "noimu.bin"
    write_dataflash(noimu, with_imu=False)
    with pytest.raises(LogError, match="noimu.bin: no IMU messages; the log has ATT, GPS, MAG, MSG"):
        read_dataflash(noimu)


@pytest.mark.parametrize("layout", [k for k in DATAFLASH_LAYOUTS if k != "4.1"])
def test_dataflash_every_generation_reads_the_same(tmp_path, layout):
    """TimeMS (3.2), TimeUS with RAlt (3.3), 3.5, 4.0 (HDp, Yaw) and separate IMU2/GPS types give
    the log that the 4.1 layout (instance field I) gives."""
    newest, old = tmp_path / "new.bin", tmp_path / f"{layout}.bin"
    write_dataflash(newest)
    write_dataflash(old, layout=layout)
    a, b = read_dataflash(newest), read_dataflash(old)
    assert set(b.streams) == {"imu", "mag", "gps", "ref"}
    for kind in a.streams:
        np.testing.assert_allclose(b[kind].t, a[kind].t, rtol=0, atol=1e-9, err_msg=kind)
        np.testing.assert_allclose(b[kind].data, a[kind].data, rtol=1e-6, atol=1e-9, err_msg=kind)
    second = read_dataflash(old, instances={"IMU": 1})["imu"].data[:, 0]
    np.testing.assert_allclose(second, 0.01, rtol=1e-6)  # IMU2 is instance 1
    assert b.meta["declination_deg"] == pytest.approx(np.degrees(0.05))


def test_dataflash_zero_magnetometer_is_flagged_not_used(tmp_path):
    some = tmp_path / "some.bin"
    write_dataflash(some, zero_mag=2)
    log = read_dataflash(some)
    assert len(log["mag"]) == 50 and log.meta["mag_zero_samples"] == 50  # every other sample zero
    assert np.all(np.linalg.norm(log["mag"].data, axis=1) > 40)
    none = tmp_path / "none.bin"
    write_dataflash(none, zero_mag=1)
    log = read_dataflash(none)
    assert "mag" not in log and log.meta["mag_zero_samples"] == 100
    assert "100 of 100 MAG samples are (0, 0, 0)" in log.meta["mag_unused"]


def test_dataflash_truncated_and_corrupted(tmp_path):
    p = tmp_path / "flight.bin"
    write_dataflash(p)
    raw = p.read_bytes()
    cut = tmp_path / "cut.bin"
    cut.write_bytes(raw[: len(raw) - 10])
    with pytest.raises(LogError, match=r"cut.bin: truncated: the last \d+ bytes are not a whole message"):
        read_foreign(cut)
    assert "truncated" in read_dataflash(cut, salvage=True).meta["salvaged"]
    bad = tmp_path / "bad.bin"
    b = bytearray(raw)
    b[len(b) // 2: len(b) // 2 + 200] = bytes(200)
    bad.write_bytes(bytes(b))
    with pytest.raises(LogError, match="bad.bin: corrupted: pymavlink skipped damaged bytes"):
        read_foreign(bad)
    assert len(read_dataflash(bad, salvage=True)["imu"]) < 400


# ------------------------------------------------------------------------------------ ROS bags

def write_rosbag(path: Path, version: int, n: int = 100, with_imu: bool = True,
                 duplicate_imu: tuple[int, ...] = ()) -> dict[str, np.ndarray]:
    """A bag written with rosbags (ROS 1 file or ROS 2 directory) in ROS conventions (FLU, ENU,
    tesla, orientation x-y-z-w), from an FRD/NED truth. ``duplicate_imu``: the samples whose IMU
    message is recorded twice (same stamp and values, recorded 1 µs apart)."""
    from rosbags.typesys import Stores, get_typestore

    from mpo_ahrs.readers._common import axis_map
    from mpo_ahrs.rotations import dcm_to_quat, quat_conj, quat_multiply, quat_to_dcm

    ts = get_typestore(Stores.ROS1_NOETIC if version == 1 else Stores.ROS2_HUMBLE)
    T = ts.types
    rng = np.random.default_rng(5)
    t = 100.0 + 0.01 * np.arange(n)
    q_bn = euler_to_quat(0.2 * np.sin(t), 0.1 * np.cos(t), 1.0 + 0.1 * t)
    c_nb = np.transpose(quat_to_dcm(q_bn), (0, 2, 1))
    f_b = c_nb @ np.array([0.0, 0.0, -9.81])
    m_b = c_nb @ np.array([18.0, 2.0, 44.0])
    w_b = rng.normal(size=(n, 3))
    M = axis_map("FLU")
    q_enu_ned = quat_conj(np.array([0, np.sqrt(0.5), np.sqrt(0.5), 0]))
    q_s_enu = quat_multiply(quat_multiply(q_enu_ned, q_bn), dcm_to_quat(M))

    def header(k: float, frame: str = "imu"):
        sec = int(k)
        stamp = T["builtin_interfaces/msg/Time"](sec=sec, nanosec=int(round((k - sec) * 1e9)))
        if version == 1:
            return T["std_msgs/msg/Header"](seq=0, stamp=stamp, frame_id=frame)
        return T["std_msgs/msg/Header"](stamp=stamp, frame_id=frame)

    V3, Q = T["geometry_msgs/msg/Vector3"], T["geometry_msgs/msg/Quaternion"]

    def vec(v):
        return V3(x=float(v[0]), y=float(v[1]), z=float(v[2]))

    cov = np.zeros(9)
    if version == 1:
        from rosbags.rosbag1 import Writer

        writer, ser = Writer(path), ts.serialize_ros1
    else:
        from rosbags.rosbag2 import Writer

        writer, ser = Writer(path, version=9), ts.serialize_cdr
    with writer:
        imu_c = writer.add_connection("/imu/data", "sensor_msgs/msg/Imu", typestore=ts) if with_imu else None
        mag_c = writer.add_connection("/imu/mag", "sensor_msgs/msg/MagneticField", typestore=ts)
        fix_c = writer.add_connection("/fix", "sensor_msgs/msg/NavSatFix", typestore=ts)
        vel_c = writer.add_connection("/fix_velocity", "geometry_msgs/msg/TwistStamped", typestore=ts)
        for k in range(n):
            ns = int(round(t[k] * 1e9)) + 3_000_000  # recorded 3 ms after the stamp
            if with_imu:
                qs = q_s_enu[k]
                msg = T["sensor_msgs/msg/Imu"](
                    header=header(t[k]), orientation=Q(x=qs[1], y=qs[2], z=qs[3], w=qs[0]),
                    orientation_covariance=cov, angular_velocity=vec(M.T @ w_b[k]),
                    angular_velocity_covariance=cov, linear_acceleration=vec(M.T @ f_b[k]),
                    linear_acceleration_covariance=cov)
                for copy in range(2 if k in duplicate_imu else 1):
                    writer.write(imu_c, ns + 1000 * copy, ser(msg, "sensor_msgs/msg/Imu"))
            if k % 2 == 0:
                msg = T["sensor_msgs/msg/MagneticField"](header=header(t[k]), magnetic_field=vec(M.T @ m_b[k] * 1e-6),
                                                         magnetic_field_covariance=cov)
                writer.write(mag_c, ns + 1, ser(msg, "sensor_msgs/msg/MagneticField"))
            if k % 20 == 0:
                st = T["sensor_msgs/msg/NavSatStatus"](status=-1 if k == 0 else 0, service=1)
                msg = T["sensor_msgs/msg/NavSatFix"](header=header(t[k]), status=st, latitude=52.5, longitude=13.4,
                                                     altitude=50.0 + k, position_covariance=cov,
                                                     position_covariance_type=0)
                writer.write(fix_c, ns + 2, ser(msg, "sensor_msgs/msg/NavSatFix"))
                tw = T["geometry_msgs/msg/Twist"](linear=vec([3.0, 4.0, 0.5]), angular=vec([0, 0, 0]))
                msg = T["geometry_msgs/msg/TwistStamped"](header=header(t[k] + 0.01), twist=tw)
                writer.write(vel_c, ns + 3, ser(msg, "geometry_msgs/msg/TwistStamped"))
    return {"t": t, "q": q_bn, "f": f_b, "m": m_b, "w": w_b}


@pytest.mark.parametrize("version", [1, 2])
def test_rosbag_conventions(tmp_path, version):
    p = tmp_path / ("run.bag" if version == 1 else "run_bag")
    truth = write_rosbag(p, version)
    assert detect_format(p) == "ros_bag"
    log = read_foreign(p)
    np.testing.assert_allclose(log.t_imu, truth["t"], atol=1e-9)  # header stamps, not record times
    np.testing.assert_allclose(log.gyro, truth["w"], atol=1e-12)
    np.testing.assert_allclose(log.accel, truth["f"], atol=1e-12)
    np.testing.assert_allclose(log["mag"].data, truth["m"][::2], atol=1e-9)
    q = log["ref"].data
    np.testing.assert_allclose(q * np.sign(np.sum(q * truth["q"], axis=1, keepdims=True)), truth["q"], atol=1e-12)
    gps = log["gps"]
    assert len(gps) == 4  # five fixes, the first without a fix
    np.testing.assert_allclose(gps.data[:, 3:], np.tile([4.0, 3.0, -0.5], (4, 1)))  # ENU -> NED
    np.testing.assert_allclose(gps.column("alt"), 50.0 + np.array([20, 40, 60, 80]))


def test_rosbag_missing_imu_and_choice(tmp_path):
    p = tmp_path / "noimu.bag"
    write_rosbag(p, 1, with_imu=False)
    with pytest.raises(LogError, match=r"noimu.bag: no sensor_msgs/Imu topic; "
                                       r"the bag has /fix \(sensor_msgs/msg/NavSatFix\), /fix_velocity"):
        read_foreign(p)
    with pytest.raises(LogError, match="topic '/nope' for mag is not a sensor_msgs/msg/MagneticField topic"):
        read_rosbag(tmp_path / "noimu.bag", topics={"mag": "/nope"})
    cut = tmp_path / "cut.bag"
    cut.write_bytes(p.read_bytes()[:3000])
    with pytest.raises(LogError, match="cut.bag"):
        read_foreign(cut)


def test_axes_option_rotates_body_frame_consistently(sample_log):
    """Re-expressing a log in another body frame changes body components but not the physics:
    the specific force and field rotated to NED by the (re-expressed) reference are unchanged."""
    turned = read_foreign(SAMPLE, axes="RBD")  # x right, y back, z down: 90° yaw mount
    np.testing.assert_allclose(turned.accel[:, 0], -sample_log.accel[:, 1])
    np.testing.assert_allclose(turned.accel[:, 1], sample_log.accel[:, 0])
    np.testing.assert_allclose(turned.accel[:, 2], sample_log.accel[:, 2])
    j = np.clip(np.searchsorted(sample_log["ref"].t, sample_log.t_imu), 0, len(sample_log["ref"]) - 1)
    f_ned = quat_rotate(sample_log["ref"].data[j], sample_log.accel)
    np.testing.assert_allclose(quat_rotate(turned["ref"].data[j], turned.accel), f_ned, atol=1e-9)
    assert turned.meta["axes"] == "sensor RBD mapped to FRD"
    same = read_foreign(SAMPLE, axes="FRD")
    np.testing.assert_allclose(same.accel, sample_log.accel)
    with pytest.raises(LogError, match="right-handed"):
        read_foreign(SAMPLE, axes="FRU")


# ------------------------------------------------------------- duplicates in binary formats

def _ulog_with_duplicates(path: Path) -> int:
    """The SITL log's sensor_combined with samples 10, 11 and 500 logged twice; its sample count."""
    def edit(u):
        ds = next(d for d in u.data_list if d.name == "sensor_combined")
        for name, values in ds.data.items():
            ds.data[name] = np.insert(values, [11, 12, 501], values[[10, 11, 500]])

    rewrite_ulog(SITL, path, {"sensor_combined", "vehicle_attitude"}, edit)
    return len(ULog(str(SITL), ["sensor_combined"]).data_list[0].data["timestamp"])


@pytest.mark.parametrize("fmt", ["ulog", "dataflash", "rosbag1", "rosbag2"])
def test_binary_readers_report_duplicate_samples(tmp_path, fmt):
    """A message logged twice (same time, same values) is removed, never silently: a warning names
    the file, the stream and the count, and the log's metadata holds the count."""
    if fmt == "ulog":
        path = tmp_path / "dup.ulg"
        n = _ulog_with_duplicates(path)
        read, stream = read_ulog, "sensor_combined"
    elif fmt == "dataflash":
        path, n = tmp_path / "dup.bin", 400
        write_dataflash(path, duplicate_imu=(10, 11, 300))
        read, stream = read_dataflash, "IMU"
    else:
        path, n = tmp_path / ("dup.bag" if fmt == "rosbag1" else "dup_bag"), 100
        write_rosbag(path, 1 if fmt == "rosbag1" else 2, duplicate_imu=(10, 11, 50))
        read, stream = read_rosbag, "/imu/data"
    # A bag's IMU messages also carry the reference orientation: its copies are removed too.
    expected = {"imu": 3, "ref": 3} if fmt.startswith("rosbag") else {"imu": 3}
    with pytest.warns(DuplicateSamplesWarning) as caught:
        log = read(path)
    texts = sorted(str(c.message) for c in caught if issubclass(c.category, DuplicateSamplesWarning))
    assert len(texts) == len(expected)
    for text, kind in zip(texts, sorted(expected)):
        assert text.startswith(str(path)) and f"stream {kind!r}" in text and stream in text
        assert "3 exact duplicate sample(s) removed" in text
    assert log.meta["duplicates_dropped"] == expected
    assert len(log["imu"]) == n and np.all(np.diff(log["imu"].t) > 0)


def test_readers_without_duplicates_do_not_warn(tmp_path):
    path = tmp_path / "clean.bin"
    write_dataflash(path)
    with warnings.catch_warnings():
        warnings.simplefilter("error", DuplicateSamplesWarning)
        log = read_dataflash(path)
    assert "duplicates_dropped" not in log.meta
