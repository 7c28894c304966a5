"""The hard iron learned in flight from the turns, without a heading reference: an aircraft's
magnetometer with a hard iron twice the horizontal field (the simulator's upper road impairment)
must not pull its heading away, and the output says what the fit has learned."""

from __future__ import annotations

import numpy as np
import pytest

from mpo_ahrs import FLAGS, _core
from mpo_ahrs.estimate import estimate
from mpo_ahrs.evaluate import attitude_errors
from mpo_ahrs.sim import Impairments, simulate

#: The behaviour without the fit: the raw magnetometer used as it comes.
OFF = {"online_hard_iron": False, "mag_wait_for_hard_iron": False}
#: The fit switched on where the vehicle preset leaves it off (the Euler filters: see presets.rs).
ON = {"online_hard_iron": True, "mag_wait_for_hard_iron": True}
#: After the climb-out and the first turns, by which the fit has been published.
SKIP_S = 240.0


@pytest.fixture(scope="module")
def flight():
    # A tuning seed (0-99): held-out figures come from `mpo-ahrs bench road` (seeds 1000 on).
    return simulate("flight", 5, duration_s=420, impairments=Impairments(hard_iron_ratio=(2.0, 2.0)))


def _run(log, name: str, settings: dict):
    _, res = estimate(log, name, settings)
    err = attitude_errors(res.t, res.quat, log["ref"].t, log["ref"].data, skip_s=SKIP_S)
    return float(np.mean(np.abs(err.angle("yaw")))), res


@pytest.mark.parametrize("name, bound", [("ekf", 3.0), ("eskf", 3.0), ("mpo", 8.0), ("esmpo", 8.0)])
def test_a_hard_iron_twice_the_field_is_learned_from_the_turns(flight, name: str, bound: float) -> None:
    raw, _ = _run(flight, name, OFF)
    learned, res = _run(flight, name, ON if name in ("ekf", "mpo") else {})
    assert raw > 4.0 and learned < bound and learned < 0.45 * raw, (learned, raw)
    hi = res.calibration["hard_iron"]
    assert hi["stage"] == "published" and hi["turns"] > 1.0 and hi["sectors"] >= 10
    # The centre of the levelled circle: the hard iron plus the vertical field the soft iron
    # couples into the horizontal axes.
    soft = np.array(flight.meta["soft_iron"])
    centre = np.array(flight.meta["hard_iron_uT"])[:2] + soft[:2, 2] * flight.meta["earth_field_ned_uT"][2]
    assert np.linalg.norm(np.array(hi["offset"][:2]) - centre) < 0.15 * np.hypot(*flight.meta["earth_field_ned_uT"][:2])
    # Until the fit is published the aircraft's magnetometer is set aside, and says so.
    waiting = (res.flags & FLAGS["MAG_INCONSISTENT"]) != 0
    used = (res.flags & FLAGS["MAG_USED"]) != 0
    assert waiting.any() and used.any() and res.t[waiting].max() < res.t[used].min() + 1.0


@pytest.mark.parametrize("name", ["ekf", "mpo"])
def test_the_euler_filters_learn_the_hard_iron_only_when_asked(name: str) -> None:
    assert _core.vehicle_preset("aircraft", name).get("online_hard_iron", False) is False
    assert _core.vehicle_preset("aircraft", {"ekf": "eskf", "mpo": "esmpo"}[name])["online_hard_iron"]


def test_the_fit_is_off_where_the_course_is_the_heading() -> None:
    log = simulate("car", 3, duration_s=200, impairments=Impairments(hard_iron_ratio=(2.0, 2.0)))
    _, res = estimate(log, "eskf")
    assert res.calibration["hard_iron"] is None
