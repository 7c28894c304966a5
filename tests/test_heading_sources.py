"""The magnetometer weighed against the GPS course: a car whose hard iron is larger than the
horizontal field (the simulator's road impairments) must not pull the Euler filters' heading away
from the course, and the output says when the magnetometer was set aside."""

from __future__ import annotations

import copy
import re

import numpy as np
import pytest

from mpo_ahrs import FLAGS
from mpo_ahrs.estimate import estimate
from mpo_ahrs.evaluate import attitude_errors
from mpo_ahrs.sim import simulate

OFF = {"mag_course_check": False, "online_harmonic": False}


@pytest.fixture(scope="module")
def road_car():
    # A tuning seed (0-99): the figures quoted in the docs are on held-out seeds (bench road).
    return simulate("car", 7, duration_s=420, impairments="road")


def _yaw_error(log, name: str, settings: dict) -> tuple[float, int]:
    _, res = estimate(log, name, settings)
    err = attitude_errors(res.t, res.quat, log["ref"].t, log["ref"].data, skip_s=120)
    return float(np.mean(np.abs(err.angle("yaw")))), int(np.count_nonzero(res.flags & FLAGS["MAG_INCONSISTENT"]))


@pytest.mark.parametrize("name", ["ekf", "mpo"])
def test_a_magnetometer_the_course_refutes_is_set_aside(road_car, name: str) -> None:
    trusting, none_flagged = _yaw_error(road_car, name, OFF)
    judged, flagged = _yaw_error(road_car, name, {})
    assert none_flagged == 0 and flagged > 0
    assert trusting > 10.0, trusting
    assert judged < 0.3 * trusting, (judged, trusting)


@pytest.mark.parametrize("name", ["eskf", "esmpo"])
def test_the_error_state_filters_are_not_made_worse(road_car, name: str) -> None:
    # Their field monitor already sets most of this field aside; the judgement must not cost them.
    trusting, _ = _yaw_error(road_car, name, OFF)
    judged, flagged = _yaw_error(road_car, name, {})
    assert flagged > 0 and judged <= 1.05 * trusting, (judged, trusting)


def test_a_good_magnetometer_is_kept() -> None:
    log = simulate("car", 8, duration_s=300, distortion=False)
    _, res = estimate(log, "ekf")
    assert not np.any(res.flags & FLAGS["MAG_INCONSISTENT"])


@pytest.mark.parametrize("name", ["ekf", "eskf"])
def test_after_an_imu_outage_the_course_restarts_the_heading(road_car, name: str) -> None:
    # An IMU outage restarts the attitude; with the magnetometer refuted, the next course fix must
    # give the heading back (the rows must not stay HEADING_UNINITIALISED).
    imu = road_car["imu"]
    keep = (imu.t < 300.0) | (imu.t > 303.0)
    log = copy.copy(road_car)
    log.streams = dict(road_car.streams)
    log.add("imu", imu.t[keep], imu.data[keep])
    _, res = estimate(log, name)
    after = res.t > 303.0
    assert np.any(res.flags & FLAGS["IMU_GAP"])
    assert np.any(res.flags[after] & FLAGS["MAG_INCONSISTENT"])
    assert np.count_nonzero(res.flags[after] & FLAGS["HEADING_UNINITIALISED"]) < 300


def test_the_heading_restarted_from_the_course_holds() -> None:
    # A tuning seed whose hard iron holds the EKF's heading 45 deg off until the course refutes
    # it (42 s): the course restarts the heading, and with it the vertical gyro bias learned
    # against the refuted magnetometer. The next (late, position-derived) course must not be
    # carried over the restart as if the vehicle had turned through it, nor must that bias turn
    # the heading away again: before, the yaw error grew back to 18 deg (4 deg on average).
    log = simulate("car", 4, duration_s=180, impairments="road")
    _, res = estimate(log, "ekf")
    err = attitude_errors(res.t, res.quat, log["ref"].t, log["ref"].data, skip_s=60)
    yaw = np.abs(err.angle("yaw"))
    assert np.mean(yaw) < 1.5 and np.max(yaw) < 8.0, (np.mean(yaw), np.max(yaw))


def test_gps_glitches_are_rejected_without_costing_clean_runs(road_car) -> None:
    # The road set's GPS speed glitches and position jumps: the ESKF, which trusted them, swung
    # its tilt by tens of degrees; a clean drive has no fix rejected.
    def worst_tilt(settings: dict) -> tuple[float, int]:
        _, res = estimate(road_car, "eskf", settings)
        err = attitude_errors(res.t, res.quat, road_car["ref"].t, road_car["ref"].data, skip_s=120)
        tilt = max(np.max(np.abs(err.angle("roll"))), np.max(np.abs(err.angle("pitch"))))
        return float(tilt), int(np.count_nonzero(res.flags & FLAGS["GPS_REJECTED"]))

    trusting, none = worst_tilt({"gps_max_accel_mismatch": 0.0, "gps_gate_sigma": 0.0})
    screened, rejected = worst_tilt({})
    assert none == 0 and rejected > 0
    assert screened < trusting, (screened, trusting)
    _, clean = estimate(simulate("car", 8, duration_s=300), "eskf")
    assert not np.any(clean.flags & FLAGS["GPS_REJECTED"])


def _level_fit_from_truth(log) -> np.ndarray:
    """The level field model ``h = R(ψ)ᵀ (X, Y) + b`` fitted by batch least squares to the
    magnetometer levelled by the true attitude, against the true heading: the offset ``b``."""
    from mpo_ahrs.evaluate import interpolate_quat
    from mpo_ahrs.rotations import quat_to_dcm

    mag = log["mag"]
    c = quat_to_dcm(interpolate_quat(log["ref"].t, log["ref"].data, mag.t))
    m_n = np.einsum("nij,nj->ni", c, mag.data)
    psi = np.arctan2(c[:, 1, 0], c[:, 0, 0])
    cs, sn = np.cos(psi), np.sin(psi)
    hx, hy = m_n[:, 0] * cs + m_n[:, 1] * sn, -m_n[:, 0] * sn + m_n[:, 1] * cs
    one, zero = np.ones_like(cs), np.zeros_like(cs)
    a = np.vstack([np.column_stack([cs, sn, one, zero]), np.column_stack([-sn, cs, zero, one])])
    x = np.linalg.lstsq(a, np.concatenate([hx, hy]), rcond=None)[0]
    return x[2:]


@pytest.fixture(scope="module")
def distorted_car():
    # The default distortion (a hard iron of 5-20 uT and soft iron), which a few turns calibrate.
    return simulate("car", 7, duration_s=420)


@pytest.mark.parametrize("name", ["ekf", "mpo", "eskf", "esmpo"])
def test_the_online_calibration_is_reported(distorted_car, name: str) -> None:
    from mpo_ahrs.estimate import make_estimator

    fresh = make_estimator(name, distorted_car.meta).calibration()
    assert (fresh["online"], fresh["stage"], fresh["fixes"], fresh["published"]) == (True, "collecting", 0, False)
    assert fresh["level_field"] is None and fresh["harmonic"] is None and fresh["trust"] == "unproven"
    _, res = estimate(distorted_car, name)
    cal = res.calibration
    assert cal["stage"] in ("level", "harmonic") and cal["published"], cal
    assert cal["sectors"] >= 8 and cal["sectors_total"] == 12 and cal["turns"] > 1.0 and cal["fixes"] > 100
    # The hard iron it learned is the one a batch fit on the true attitude finds.
    offset = np.array(cal["level_field"]["offset"])
    truth = _level_fit_from_truth(distorted_car)
    assert np.linalg.norm(offset - truth) < 0.1 * np.linalg.norm(truth), (offset, truth)
    off = make_estimator(name, distorted_car.meta, {"online_harmonic": False}).calibration()
    assert (off["online"], off["stage"]) == (False, "off")


def test_estimate_prints_the_online_calibration(distorted_car, tmp_path, capsys) -> None:
    from mpo_ahrs.cli import main
    from mpo_ahrs.io import write_log

    path = tmp_path / "road.h5"
    write_log(distorted_car, path)
    assert main(["estimate", str(path), "-o", str(tmp_path / "out.h5"), "--quiet"]) == 0
    out = capsys.readouterr().out
    assert re.search(r"online magnetometer calibration: stage (level|harmonic) \(in use\), \d+ course fixes, "
                     r"[\d.]+ turns, \d+ of 12 heading sectors, hard iron", out), out


def test_a_road_field_too_disturbed_to_calibrate_says_why(road_car) -> None:
    # The road's field anomalies are as strong as the horizontal field: with the headings driven,
    # the level model stays unpublished, and the reason (its field against the scatter about the
    # fit) is reported and printed.
    from mpo_ahrs.cli import calibration_note

    _, res = estimate(road_car, "ekf")
    cal = res.calibration
    assert cal["sectors"] >= 8 and cal["largest_gap_deg"] <= 90 and cal["turns"] > 2, cal
    assert cal["stage"] == "collecting" and not cal["published"], cal
    assert 1.0 < cal["field_to_scatter"] < cal["min_field_to_scatter"] == 3.0, cal
    assert "not published: the field is" in calibration_note(cal)
