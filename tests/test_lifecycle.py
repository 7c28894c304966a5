"""The calls that steer a running estimator: ``state``/``set_state`` continue bit for bit,
``reset`` gives a new estimator's output, ``set_heading`` sets the yaw and keeps the tilt and the
gyroscope bias. On a simulated car drive, for every estimator."""

from __future__ import annotations

import numpy as np
import pytest

from mpo_ahrs.estimate import ESTIMATORS, make_estimator
from mpo_ahrs.log import SensorLog
from mpo_ahrs.sim import simulate

SPLIT = 40.0


@pytest.fixture(scope="module")
def car_log() -> SensorLog:
    return simulate("car", 0, duration_s=80.0)


def span(log: SensorLog, t0: float, t1: float) -> dict[str, np.ndarray]:
    """The samples with ``t0 <= t < t1`` as ``process`` arguments."""
    kw = {}
    for kind in ("imu", "mag", "gps"):
        s = log[kind]
        sel = (s.t >= t0) & (s.t < t1)
        kw["t_imu" if kind == "imu" else f"t_{kind}"], kw[kind] = s.t[sel], s.data[sel]
    return kw


def same_bits(a: dict[str, np.ndarray], b: dict[str, np.ndarray]) -> bool:
    return all(np.array_equal(np.ascontiguousarray(a[k]).view(np.uint8), np.ascontiguousarray(b[k]).view(np.uint8))
               for k in ("quat", "euler", "gyro_bias", "sigma", "flags"))


@pytest.mark.parametrize("name", list(ESTIMATORS))
def test_state_round_trip_is_bit_identical(car_log: SensorLog, name: str) -> None:
    a = make_estimator(name, car_log.meta)
    a.process(**span(car_log, 0.0, SPLIT))
    st = a.state()
    ahead = a.process(**span(car_log, SPLIT, np.inf))
    b = make_estimator(name, car_log.meta)
    b.set_state(st)
    assert same_bits(b.process(**span(car_log, SPLIT, np.inf)), ahead)
    # Wound back, the estimator itself repeats its output (the sample times restart with it).
    a.set_state(st)
    assert same_bits(a.process(**span(car_log, SPLIT, np.inf)), ahead)
    # Without the state the second half differs: the state carried something.
    assert not same_bits(make_estimator(name, car_log.meta).process(**span(car_log, SPLIT, np.inf)), ahead)
    with pytest.raises(ValueError, match="other settings"):
        make_estimator(name, car_log.meta, {"gyro_noise": 0.01}).set_state(st)
    other = next(n for n in ESTIMATORS if n != name)
    with pytest.raises(ValueError, match="cannot be given"):
        make_estimator(other, car_log.meta).set_state(st)


@pytest.mark.parametrize("name", list(ESTIMATORS))
def test_reset_gives_a_new_estimators_output(car_log: SensorLog, name: str) -> None:
    fresh = make_estimator(name, car_log.meta).process(**span(car_log, 0.0, SPLIT))
    a = make_estimator(name, car_log.meta)
    a.process(**span(car_log, 0.0, SPLIT))
    a.reset()
    # The sample times start afresh too: the same samples are accepted again.
    assert same_bits(a.process(**span(car_log, 0.0, SPLIT)), fresh)


@pytest.mark.parametrize("name", list(ESTIMATORS))
def test_set_heading_keeps_tilt_and_bias(car_log: SensorLog, name: str) -> None:
    a = make_estimator(name, car_log.meta)
    with pytest.raises(ValueError, match="not started"):
        a.set_heading(1.0)
    a.process(**span(car_log, 0.0, 10.0))
    before = a.output()
    a.set_heading(2.0)
    after = a.output()
    assert abs(after["euler"][2] - 2.0) < 1e-12
    np.testing.assert_allclose(after["euler"][:2], before["euler"][:2], rtol=0, atol=1e-12)
    assert np.array_equal(after["gyro_bias"], before["gyro_bias"])
    with pytest.raises(ValueError, match="finite"):
        a.set_heading(float("nan"))
