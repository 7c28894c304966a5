"""Rate independence: the same simulated motion sampled at 50, 100, 250 and 1000 Hz, and with the
magnetometer at its own rate, gives the same estimate to within its noise.

The magnetometer's heading is offset by a constant 8° (a residual the course cannot remove), so
the heading settles between the magnetometer and the GPS course in the proportion of their
information per second. With per-sample noise settings a faster magnetometer got more of it: the
EKF's yaw error went from 0.55° at 100 Hz to 7.0° at 250 Hz on this drive. The judgement against
the course and the online calibration, which would learn the offset, are off so that the weighting
itself is measured.
"""

from __future__ import annotations

import numpy as np
import pytest

from mpo_ahrs.estimate import estimate
from mpo_ahrs.evaluate import attitude_errors
from mpo_ahrs.log import SensorLog
from mpo_ahrs.sim import Impairments, simulate

OFFSET_DEG = 8.0
DURATION_S = 200.0
SKIP_S = 60.0
SETTINGS = {"online_harmonic": False, "mag_course_check": False}
#: "Within its noise": the sensor noise is drawn afresh at each rate, which moves the mean absolute
#: errors of one drive by up to ~0.1°.
RATIO, SLACK_DEG = 1.2, 0.15


def _offset_mag(log: SensorLog, deg: float) -> SensorLog:
    """The log with its magnetometer's field turned about the body z axis by ``deg``."""
    a = np.radians(deg)
    m = log["mag"].data
    turned = np.column_stack([np.cos(a) * m[:, 0] - np.sin(a) * m[:, 1],
                              np.sin(a) * m[:, 0] + np.cos(a) * m[:, 1], m[:, 2]])
    out = SensorLog(dict(log.streams), dict(log.meta))
    out.add("mag", log["mag"].t, turned)
    return out


def _drive(rate_hz: float, mag_rate_hz: float | None = None) -> SensorLog:
    imp = Impairments(mag_rate_hz=mag_rate_hz)
    return _offset_mag(simulate("car", 5, duration_s=DURATION_S, rate_hz=rate_hz, distortion=False,
                                impairments=imp), OFFSET_DEG)


def _mean_abs(log: SensorLog, name: str) -> np.ndarray:
    _, res = estimate(log, name, SETTINGS)
    err = attitude_errors(res.t, res.quat, log["ref"].t, log["ref"].data, skip_s=SKIP_S)
    return np.array([np.mean(np.abs(err.angle(a))) for a in ("roll", "pitch", "yaw")])


def _assert_close(got: np.ndarray, base: np.ndarray, what: str) -> None:
    bound = np.maximum(RATIO * base, base + SLACK_DEG)
    low = np.minimum(base / RATIO, base - SLACK_DEG)
    assert np.all(got <= bound) and np.all(got >= low), f"{what}: {got.round(2)} deg against {base.round(2)} at 100 Hz"


@pytest.fixture(scope="module")
def drives() -> dict[float, SensorLog]:
    return {hz: _drive(hz) for hz in (50.0, 100.0, 250.0, 1000.0)}


@pytest.mark.parametrize("name, rates", [("ekf", (50.0, 250.0, 1000.0)), ("eskf", (50.0, 250.0, 1000.0)),
                                         ("mpo", (50.0, 250.0, 1000.0)), ("esmpo", (50.0, 250.0, 1000.0))])
def test_same_motion_at_every_rate_gives_the_same_estimate(drives, name, rates):
    base = _mean_abs(drives[100.0], name)
    # The offset is seen: the yaw settles off the truth, by the same amount at every rate.
    assert base[2] > 0.3, base
    for hz in rates:
        _assert_close(_mean_abs(drives[hz], name), base, f"{name} at {hz:g} Hz")


@pytest.mark.parametrize("name", ["ekf", "mpo", "eskf"])
def test_magnetometer_at_its_own_rate(drives, name):
    """A 25 Hz magnetometer beside a 250 Hz IMU weighs what a 100 Hz one beside a 100 Hz IMU does:
    its interval is its own, not the IMU's."""
    log = _drive(250.0, mag_rate_hz=25.0)
    assert len(log["mag"].t) * 10 == pytest.approx(len(log["imu"].t), rel=0.01)
    _assert_close(_mean_abs(log, name), _mean_abs(drives[100.0], name), f"{name}, magnetometer at 25 Hz")
