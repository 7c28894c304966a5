"""The core's vehicle presets, as the bindings and ``estimate`` hand them to every estimator."""

import pytest

from mpo_ahrs import _core
from mpo_ahrs.estimate import make_estimator, vehicle_settings


def test_presets_follow_the_vehicle():
    car = _core.vehicle_preset("car", "mpo")
    assert car == {"gps_course_is_heading": True, "body_velocity": "forward", "accel_when_gps": True, "q_scale": 3.0}
    air = _core.vehicle_preset("aircraft", "mpo", True)
    assert air == {"gps_course_is_heading": False, "body_velocity": "gps", "accel_when_gps": False,
                   "q_scale": 100.0, "heading_noise": 0.5}
    # The logs' name of an aircraft run; the MPO-only entries stay out of the other estimators.
    assert _core.vehicle_preset("flight", "ekf", True) == {k: air[k] for k in ("gps_course_is_heading", "body_velocity",
                                                                                 "accel_when_gps")}
    assert "q_scale" not in _core.vehicle_preset("unknown", "mpo")
    assert _core.VEHICLES == ["car", "aircraft", "unknown"]


def test_unknown_names_are_refused_with_the_choices():
    with pytest.raises(ValueError, match="car, aircraft, unknown"):
        _core.vehicle_preset("boat", "ekf")
    with pytest.raises(ValueError, match="ekf, mpo, eskf, esmpo"):
        _core.vehicle_preset("car", "vqf")


def test_estimate_builds_the_preset_filter():
    # A vehicle the core has no preset for runs as unknown; the log's course rule overrides.
    assert vehicle_settings({"vehicle": "rover"}, "mpo") == _core.vehicle_preset("unknown", "mpo")
    assert vehicle_settings({"vehicle": "car", "gps_course_is_heading": False})["gps_course_is_heading"] is False
    est = make_estimator("mpo", {"vehicle": "flight"})
    assert est.settings()["q_scale"] == 100.0 and est.settings()["accel_when_gps"] is False
