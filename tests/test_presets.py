"""The core's vehicle presets, as the bindings and ``estimate`` hand them to every estimator: each
kind's documented behaviour, its refusal of unknown kinds, and the heading of a log without a
magnetometer."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest

from mpo_ahrs import FLAGS, _core
from mpo_ahrs.cli import main
from mpo_ahrs.estimate import estimate, make_estimator, vehicle_settings
from mpo_ahrs.evaluate import attitude_errors
from mpo_ahrs.io import write_log
from mpo_ahrs.log import VEHICLES, LogError, SensorLog
from mpo_ahrs.sim import simulate

DOCS = Path(__file__).resolve().parents[1] / "docs" / "vehicles.md"
KINDS = ["car", "aircraft", "multicopter", "handheld", "unknown"]
HANDHELD_ES = {"accel_soft": 4.0, "gyro_noise": 0.002, "rest_gyro": 0.02, "accel_lp_order": 2, "tilt_noise": 0.003,
               "bias_walk": 1e-4, "rest_bias_noise": 0.01}


def test_presets_follow_the_vehicle():
    car = _core.vehicle_preset("car", "mpo")
    assert car == {"gps_course_is_heading": True, "body_velocity": "forward", "accel_when_gps": True,
                   "track_starts_heading": False, "q_scale": 3.0}
    air = _core.vehicle_preset("aircraft", "mpo", True)
    assert air == {"gps_course_is_heading": False, "body_velocity": "gps", "accel_when_gps": False,
                   "track_starts_heading": True, "q_scale": 100.0, "heading_noise": 0.5}
    # The logs' name of an aircraft run; the MPO-only entries stay out of the other estimators.
    assert _core.vehicle_preset("flight", "ekf", True) == {k: air[k] for k in (
        "gps_course_is_heading", "body_velocity", "accel_when_gps", "track_starts_heading")}
    # The error-state filters learn the hard iron in flight (the Euler filters only when asked).
    assert _core.vehicle_preset("flight", "eskf")["mag_wait_for_hard_iron"] is True
    copter = {"gps_course_is_heading": False, "body_velocity": "gps", "accel_when_gps": False,
              "track_starts_heading": False, "online_hard_iron": True}
    # Only the ESKF weighs the learned hard iron's field by the fit's residual.
    assert _core.vehicle_preset("multicopter", "eskf") == {**copter, "hard_iron_error_tau": 30.0}
    assert _core.vehicle_preset("multicopter", "esmpo") == copter
    assert _core.vehicle_preset("multicopter", "mpo") == {k: v for k, v in copter.items() if k != "online_hard_iron"}
    assert "q_scale" not in _core.vehicle_preset("unknown", "mpo")
    assert _core.VEHICLES == KINDS
    assert set(VEHICLES) == set(KINDS) | {"flight", "fixed-wing", "hand-held"}


@pytest.mark.parametrize("name", ["eskf", "esmpo"])
def test_hand_held_and_unknown_error_state_settings_are_the_cross_validated_ones(name: str) -> None:
    for kind in ("handheld", "hand-held", "unknown"):
        preset = _core.vehicle_preset(kind, name)
        assert {k: preset[k] for k in HANDHELD_ES} == HANDHELD_ES
        assert make_estimator(name, {"vehicle": kind}).settings()["rest_gyro"] == 0.02
    for kind in ("car", "aircraft", "multicopter"):
        assert not set(HANDHELD_ES) & set(_core.vehicle_preset(kind, name))
    # Not the Euler filters': the cross-validation chose error-state settings.
    assert "accel_soft" not in _core.vehicle_preset("handheld", "ekf")


def test_unknown_kinds_are_refused_everywhere_with_the_choices(tmp_path):
    choices = "car, aircraft, multicopter, handheld, unknown"
    with pytest.raises(ValueError, match=choices):
        _core.vehicle_preset("boat", "ekf")
    with pytest.raises(ValueError, match=choices):
        _core.vehicle_kind("boat")
    with pytest.raises(ValueError, match="ekf, mpo, eskf, esmpo"):
        _core.vehicle_preset("car", "vqf")
    # A log whose metadata names a kind the core has no preset for: refused, not run as unknown.
    with pytest.raises(LogError, match=f"rover.*{choices}"):
        vehicle_settings({"vehicle": "rover"}, "mpo")
    log = simulate("car", 3, duration_s=20)
    log.meta["vehicle"] = "boat"
    path = tmp_path / "boat.h5"
    write_log(log, path)
    assert main(["estimate", str(path), "-o", str(tmp_path / "out.h5"), "--quiet"]) != 0
    # The message the docs quote is the core's.
    with pytest.raises(ValueError) as e:
        _core.vehicle_preset("boat", "ekf")
    assert str(e.value) in DOCS.read_text(encoding="utf-8")


def test_estimate_builds_the_preset_filter():
    assert vehicle_settings({"vehicle": "car", "gps_course_is_heading": False})["gps_course_is_heading"] is False
    est = make_estimator("mpo", {"vehicle": "flight"})
    assert est.settings()["q_scale"] == 100.0 and est.settings()["accel_when_gps"] is False


def test_the_documented_table_is_the_cores():
    text = DOCS.read_text(encoding="utf-8")
    table = text[text.index("<!-- vehicle table"):].split("\n\n")[0].splitlines()[1:]
    header = [c.strip() for c in table[0].strip("|").split("|")]
    keys = {"course is the heading": "course_is_heading", "crab or side slip": "side_slip", "may hover": "hovers",
            "turns on the spot": "turns_on_spot", "points up": "points_up",
            "heading without magnetometer": "heading_without_mag", "recommended estimator": "recommended"}
    assert header[0] == "kind" and set(header[1:]) == set(keys)
    rows = {}
    for line in table[2:]:
        cells = [c.strip().strip("`") for c in line.strip("|").split("|")]
        rows[cells[0]] = dict(zip(header[1:], cells[1:]))
    assert list(rows) == _core.VEHICLES
    for kind, row in rows.items():
        core = _core.vehicle_kind(kind)
        for col, key in keys.items():
            want = core[key] if key == "recommended" else ("yes" if core[key] else "no")
            assert row[col] == want, (kind, col)


# ------------------------------------------------------------------------- no magnetometer


def _without_mag(log: SensorLog, vehicle: str | None = None) -> SensorLog:
    out = SensorLog({k: v for k, v in log.streams.items() if k != "mag"}, dict(log.meta))
    if vehicle:
        out.meta["vehicle"] = vehicle
    return out


@pytest.fixture(scope="module")
def car_no_mag():
    return _without_mag(simulate("car", 5, duration_s=240))


@pytest.mark.parametrize("name", ["ekf", "mpo", "eskf", "esmpo"])
def test_a_car_without_magnetometer_takes_its_heading_from_the_course(car_no_mag, name: str) -> None:
    # No use_mag=false needed: the first course fix starts the heading.
    _, res = estimate(car_no_mag, name)
    uninitialised = res.flags & FLAGS["HEADING_UNINITIALISED"] != 0
    first_course = res.t[np.argmax(res.flags & FLAGS["COURSE_USED"] != 0)]
    assert uninitialised.any() and not uninitialised[res.t > first_course + 1.0].any()
    err = attitude_errors(res.t, res.quat, car_no_mag["ref"].t, car_no_mag["ref"].data, skip_s=60)
    assert np.mean(np.abs(err.angle("yaw"))) < 1.0
    assert not np.any(res.flags & FLAGS["MAG_INCONSISTENT"])


@pytest.fixture(scope="module")
def flight():
    return simulate("flight", 5, duration_s=300)


def test_an_aircraft_without_magnetometer_starts_from_its_track(flight):
    _, res = estimate(_without_mag(flight), "eskf")
    assert not np.any(res.flags[res.t > 120] & FLAGS["HEADING_UNINITIALISED"])
    err = attitude_errors(res.t, res.quat, flight["ref"].t, flight["ref"].data, skip_s=120)
    assert np.mean(np.abs(err.angle("yaw"))) < 5.0


@pytest.mark.parametrize("name", ["ekf", "eskf", "esmpo"])
def test_without_magnetometer_a_multicopters_yaw_is_flagged_relative(flight, name: str) -> None:
    # The same motion declared a multicopter: its track is not its heading, so nothing observes the
    # heading; every row says so, the yaw stays finite, and the tilt does not suffer for it.
    log = _without_mag(flight, "multicopter")
    _, res = estimate(log, name)
    assert np.all(res.flags & FLAGS["HEADING_UNINITIALISED"])
    assert np.all(np.isfinite(res.euler)) and np.all(np.isfinite(res.quat))
    assert not np.any(res.flags & FLAGS["GPS_ACCEL_USED"])


def test_estimate_says_when_the_yaw_is_relative(flight, tmp_path, capsys):
    path = tmp_path / "copter.h5"
    write_log(_without_mag(flight, "multicopter"), path)
    assert main(["estimate", str(path), "-o", str(tmp_path / "out.h5"), "--estimator", "eskf", "--quiet"]) == 0
    out = capsys.readouterr().out
    n = re.search(r"the yaw is relative, not a heading, on (\d+) of (\d+) samples", out)
    assert n and n.group(1) == n.group(2), out
    assert "multicopter" in out


# ------------------------------------------------------------------------- multicopter


@pytest.fixture(scope="module")
def copter():
    # A tuning seed (0-99); held-out figures are in docs/vehicles.md.
    return simulate("multicopter", 6, duration_s=300)


def _tilt_rms(log: SensorLog, name: str, settings: dict) -> float:
    _, res = estimate(log, name, settings)
    err = attitude_errors(res.t, res.quat, log["ref"].t, log["ref"].data, skip_s=60)
    return float(np.sqrt(np.mean(err.angle("roll") ** 2 + err.angle("pitch") ** 2)))


@pytest.mark.parametrize("name", ["ekf", "mpo", "eskf", "esmpo"])
def test_the_multicopter_preset_levels_by_the_gps_acceleration(copter, name: str) -> None:
    # Per-sample levelling cannot follow a multicopter's starts and stops; the GPS acceleration can.
    per_sample = _tilt_rms(copter, name, {"accel_when_gps": True})
    preset = _tilt_rms(copter, name, {})
    # RMS of roll and pitch together (√2 × the per-axis figures of docs/vehicles.md). The MPOs gain
    # less than the Kalman filters, and the ESMPO least: on this tuning drive hardly at all (on the
    # held-out seeds of the docs, 1.8° → 1.2° per axis).
    bound = {"ekf": (0.4, 0.6), "eskf": (0.4, 0.6), "mpo": (0.5, 1.2), "esmpo": (1.0, 3.0)}[name]
    assert preset < bound[0] * per_sample and preset < bound[1], (preset, per_sample)
