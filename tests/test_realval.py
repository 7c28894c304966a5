"""Real logs end to end (issue 6): ``estimate`` directly on each foreign format, and the
validation against onboard estimates (``mpo_ahrs.realval``, ``mpo-ahrs compare``)."""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation, Slerp

from mpo_ahrs.cli import main
from mpo_ahrs.estimate import estimate_file
from mpo_ahrs.io import read_log
from mpo_ahrs.log import LogError, SensorLog
from mpo_ahrs.realval import (BOUNDS_DEG, compare_log, magnetometer_rule, plot_comparison, reference_checks,
                              scoring_window)
from mpo_ahrs.rotations import euler_to_quat

DATA = Path(os.environ.get("MPO_AHRS_SHARED", Path(__file__).resolve().parents[2] / "shared")) / "data"
SAMPLE = DATA / "px4" / "sample.ulg"
FILES = {
    "broad": DATA / "broad" / "02_undisturbed_slow_rotation_B.hdf5",
    "px4_ulog": SAMPLE,
    "umn_thor": DATA / "umn_thor" / "thor_flight75.mat",
    "xio_csv": DATA / "xio_fusion" / "sensor_data.csv",
}
G = 9.80665


def scipy_euler_deg(q: np.ndarray) -> np.ndarray:
    """Z-Y-X (yaw, pitch, roll) of body-to-NED scalar-first quaternions, as roll, pitch, yaw."""
    zyx = Rotation.from_quat(q[:, [1, 2, 3, 0]]).as_euler("ZYX", degrees=True)
    return zyx[:, ::-1]


@pytest.mark.parametrize("fmt", list(FILES))
def test_estimate_runs_directly_on_each_format(fmt, tmp_path):
    path = FILES[fmt]
    out = tmp_path / "est.h5"
    counts = estimate_file(path, out, "ekf")
    log = read_log(path)
    est = read_log(out, required=())
    # One unit quaternion per IMU sample, at the IMU times, and the log's reference carried along.
    np.testing.assert_array_equal(est["est"].t, log.t_imu)
    q = est["est"].data[:, :4]
    assert np.all(np.isfinite(q)) and np.allclose(np.linalg.norm(q, axis=1), 1.0, atol=1e-9)
    assert counts["ACCEL_USED"] > 0 and counts["NOT_INITIALISED"] <= 1
    assert ("ref" in est) == ("ref" in log)
    if "ref" in log:
        np.testing.assert_array_equal(est["ref"].data, log["ref"].data)
    assert est.meta["estimator"] == "ekf" and est.meta["format"] == fmt


@pytest.fixture(scope="module")
def sample_log() -> SensorLog:
    return read_log(SAMPLE)


@pytest.fixture(scope="module")
def sample_comparison(sample_log):
    return compare_log(sample_log)


def test_sample_ulg_agrees_with_the_onboard_estimate(sample_log, sample_comparison):
    comp = sample_comparison
    t0, t1 = comp.window_s
    assert t0 == pytest.approx(sample_log.t_imu[0] + 10.0) and t1 == sample_log.t_imu[-1]
    ref = sample_log["ref"]
    inside = (ref.t >= t0) & (ref.t <= t1)
    for name, a in comp.agreements.items():
        assert a.within_bounds() == {"roll": True, "pitch": True, "yaw": True}, (name, a.rms_deg)
        # The RMS recomputed independently: scipy's Euler angles of the estimate interpolated
        # (slerp) at the reference times.
        q_est = euler_to_quat(a.euler_est[:, 0], a.euler_est[:, 1], a.euler_est[:, 2])
        slerp = Slerp(a.t_est, Rotation.from_quat(q_est[:, [1, 2, 3, 0]]))
        e = slerp(ref.t[inside]).as_euler("ZYX", degrees=True)[:, ::-1]
        r = scipy_euler_deg(ref.data[inside])
        d = (e - r + 180.0) % 360.0 - 180.0
        rms = np.sqrt(np.mean(d ** 2, axis=0))
        np.testing.assert_allclose([a.rms_deg[x] for x in ("roll", "pitch", "yaw")], rms, atol=0.02)
        assert a.samples == np.count_nonzero(inside)
    assert "as logged" in comp.magnetometer and comp.settings == {}


def test_plots_are_written(sample_comparison, tmp_path):
    paths = plot_comparison(sample_comparison, tmp_path / "plots")
    assert [p.name for p in paths] == ["sample_angles.png", "sample_diff.png"]
    for p in paths:
        assert p.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and p.stat().st_size > 10_000


def _still_log(ref_tilt_deg: tuple[float, float], n: int = 2000) -> SensorLog:
    """At rest, level accelerometer; the reference tilted by ``ref_tilt_deg`` (roll, pitch)."""
    rng = np.random.default_rng(1)
    t = 0.01 * np.arange(n)
    imu = np.c_[rng.normal(0, 1e-3, (n, 3)), rng.normal(0, 0.01, (n, 2)), -G + rng.normal(0, 0.01, n)]
    log = SensorLog(meta={"source": "still", "vehicle": "car"})
    log.add("imu", t, imu)
    r, p = np.radians(ref_tilt_deg)
    log.add("ref", t, euler_to_quat(np.full(n, r), np.full(n, p), np.zeros(n)))
    return log


def test_reference_tilt_at_rest_measures_the_reference_offset():
    checks = reference_checks(_still_log((1.0, -0.5)))["tilt_at_rest"]
    assert checks["roll_mean"] == pytest.approx(1.0, abs=0.02)
    assert checks["pitch_mean"] == pytest.approx(-0.5, abs=0.02)
    assert checks["samples"] > 1500


def test_heading_vs_track_recovers_wind_and_heading_offset():
    # Straight legs at 15 m/s airspeed in four headings, 6 m/s wind towards the east; the
    # reference heading is 2° too small.
    rng = np.random.default_rng(2)
    headings = np.repeat(np.radians([10.0, 100.0, 190.0, 280.0]), 20)
    n = len(headings)
    t = np.arange(n, dtype=float)
    wind = np.array([0.0, 6.0])
    v = 15.0 * np.c_[np.cos(headings), np.sin(headings)] + wind + rng.normal(0, 0.05, (n, 2))
    log = SensorLog(meta={"source": "legs", "vehicle": "flight"})
    log.add("imu", t, np.c_[np.zeros((n, 5)), np.full(n, -G)])
    log.add("gps", t, np.c_[np.full(n, 45.0), np.full(n, 7.0), np.full(n, 300.0), v, np.zeros(n)])
    log.add("ref", t, euler_to_quat(np.zeros(n), np.zeros(n), headings - np.radians(2.0)))
    h = reference_checks(log)["heading_vs_track"]
    assert h["wind_n_mps"] == pytest.approx(0.0, abs=0.1) and h["wind_e_mps"] == pytest.approx(6.0, abs=0.1)
    assert h["track_minus_heading_mean"] == pytest.approx(2.0, abs=0.1)
    assert h["track_minus_heading_std"] < 0.5 < h["course_minus_heading_std"]


def test_magnetometer_rule():
    rng = np.random.default_rng(4)
    n = 300
    dirs = rng.normal(size=(n, 3))
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    log = SensorLog(meta={"source": "mag"})
    log.add("mag", np.arange(n) * 0.01, 30.0 * dirs + np.array([20.0, -10.0, 25.0]))
    # Calibrated by the logger: used as it is.
    cal, settings, note = magnetometer_rule(log)
    assert cal is None and settings == {} and "as logged" in note
    # Flagged uncalibrated by the reader: not used, as by an onboard GPS/INS, and the same rule
    # as the estimate module's vehicle settings.
    log.meta["mag_calibrated"] = False
    cal, settings, note = magnetometer_rule(log)
    assert cal is None and settings == {"use_mag": False} and "not used" in note
    from mpo_ahrs.estimate import vehicle_settings

    assert vehicle_settings(log.meta)["use_mag"] is False


def test_scoring_window_uses_the_airborne_span():
    log = _still_log((0.0, 0.0))
    assert scoring_window(log) == pytest.approx((10.0, log.t_imu[-1]))
    log.meta["airborne_span_s"] = [5.0, 15.0]
    assert scoring_window(log) == pytest.approx((10.0, 15.0))
    log.meta["airborne_span_s"] = [12.0, 15.0]
    assert scoring_window(log) == pytest.approx((12.0, 15.0))
    with pytest.raises(LogError, match="before the scoring window"):
        compare_log(log, skip_s=100.0)
    del log.streams["ref"]
    with pytest.raises(LogError, match="no reference"):
        compare_log(log)


def test_cli_compare_json_and_plots(tmp_path, capsys):
    assert main(["compare", str(SAMPLE), "--estimator", "ekf", "--json", "--plots", str(tmp_path)]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["reference"] == "onboard" and set(doc["estimators"]) == {"ekf"}
    rms = doc["estimators"]["ekf"]["rms_deg"]
    assert all(rms[a] <= BOUNDS_DEG[a] for a in rms)
    assert doc["reference_checks"]["tilt_at_rest"]["samples"] > 0
    assert sorted(Path(p).name for p in doc["plots"]) == ["sample_angles.png", "sample_diff.png"]
    assert main(["compare", str(FILES["xio_csv"])]) == 2
    assert "no reference" in capsys.readouterr().err


@pytest.fixture(scope="module")
def thor_mpo_comparison():
    return compare_log(read_log(FILES["umn_thor"]), ["mpo"])


def test_mpo_agrees_with_the_thor_gps_ins(thor_mpo_comparison):
    """The MPO on Thor (no magnetometer: heading from the GPS course at start-up and the GPS
    acceleration in turns, through its full linearisation), airborne part, the settings of every
    log. Before the fix its design covariance gated every GPS acceleration out after the ground
    phase (46/31/28 deg)."""
    a = thor_mpo_comparison.agreements["mpo"]
    assert a.within_bounds()["roll"] and a.within_bounds()["pitch"], a.rms_deg
    # Yaw within the 5 deg (4.87 measured; the EKF: 2.83).
    assert a.within_bounds()["yaw"], a.rms_deg
    # Independent check of the roll RMS from the difference series itself, and that the GPS
    # acceleration is used, not gated out.
    t0, t1 = thor_mpo_comparison.window_s
    keep = (a.errors.t >= t0) & (a.errors.t <= t1)
    assert np.sqrt(np.mean(a.errors.angle("roll")[keep] ** 2)) == pytest.approx(a.rms_deg["roll"], rel=1e-9)
    assert a.flag_counts["GPS_ACCEL_USED"] > 20 * a.flag_counts["GPS_ACCEL_GATED"]


def test_error_state_filters_on_real_logs(sample_log):
    """`compare --estimator eskf esmpo`: the all-attitude filters through the same rule; on the
    PX4 sample within the bounds, on Thor (no magnetometer: heading from the GPS track) the ESKF
    within them too."""
    assert main(["compare", str(SAMPLE), "--estimator", "eskf", "esmpo", "--json"]) == 0
    for name, a in compare_log(sample_log, ["eskf", "esmpo"]).agreements.items():
        assert all(a.within_bounds().values()), (name, a.rms_deg)
    thor = compare_log(read_log(FILES["umn_thor"]), ["eskf"]).agreements["eskf"]
    assert all(thor.within_bounds().values()), thor.rms_deg
