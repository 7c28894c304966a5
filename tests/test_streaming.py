"""Streaming estimation: ``estimate_file`` in small chunks equals ``estimate`` in memory, bit for bit.

The long-log benchmark (``bench/studies/stream_memory.py``) shows the same on 24 hours at 1 kHz; here a
2-minute simulated car run, with chunks small enough (777 samples over all streams) that chunk
boundaries fall between the IMU, magnetometer, GPS and reference samples many times.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from mpo_ahrs import _core
from mpo_ahrs.estimate import estimate, estimate_file
from mpo_ahrs.io import read_log, write_log
from mpo_ahrs.log import SensorLog
from mpo_ahrs.sim import simulate

CHUNK = 777


@pytest.fixture(scope="module")
def car_log() -> SensorLog:
    return simulate("car", 0, duration_s=120.0)


def same_bits(a: np.ndarray, b: np.ndarray) -> bool:
    """Equal shapes and identical float64 bits (stricter than ==: -0.0 != 0.0, NaN == NaN)."""
    a, b = np.ascontiguousarray(a, np.float64), np.ascontiguousarray(b, np.float64)
    return a.shape == b.shape and np.array_equal(a.view(np.uint64), b.view(np.uint64))


@pytest.mark.parametrize("fmt", ["h5", "csv"])
def test_streamed_estimate_equals_in_memory(car_log: SensorLog, tmp_path: Path, fmt: str) -> None:
    src, dst = tmp_path / f"run.{fmt}", tmp_path / f"est.{fmt}"
    write_log(car_log, src)
    total = sum(len(s) for s in car_log.streams.values())
    assert total > 20 * CHUNK  # many chunk boundaries

    counts = estimate_file(src, dst, "ekf", chunk_samples=CHUNK)
    streamed = read_log(dst, required=())

    memory, res = estimate(read_log(src), "ekf")
    # The formats store values exactly, so the file's log estimates like the simulated one.
    _, res_original = estimate(car_log, "ekf")
    assert same_bits(res.quat, res_original.quat)

    assert set(streamed.streams) == {"est", "att", "ref"}
    for kind in ("est", "att", "ref"):
        assert same_bits(streamed[kind].t, memory[kind].t), kind
        assert same_bits(streamed[kind].data, memory[kind].data), kind
    assert same_bits(streamed["est"].t, car_log["imu"].t)  # one row per IMU sample, none dropped
    assert counts == res.flag_counts()
    # The run did aid with every sensor (so the chunk boundaries cut through real updates).
    for flag in ("ACCEL_USED", "MAG_USED", "COURSE_USED", "GPS_ACCEL_USED"):
        assert counts[flag] > 0, flag
    assert streamed.meta["estimator"] == "ekf"


def test_batch_process_equals_sample_by_sample_feed(car_log: SensorLog) -> None:
    """``process`` on a whole log (the binding runs it in blocks of IMU samples) equals feeding
    the samples one at a time in the order the core's driver documents: before IMU sample k the
    magnetometer and GPS samples stamped earlier (magnetometer first at equal times), then IMU
    sample k, then those stamped exactly t_k, then output row k."""
    imu, mag, gps = car_log["imu"], car_log["mag"], car_log["gps"]
    assert len(imu) > 5000  # several of the binding's blocks
    batch = _core.PyEkf().process(imu.t, imu.data, mag.t, mag.data, gps.t, gps.data)

    est = _core.PyEkf()
    im = ig = 0

    def feed_aux(until: float, inclusive: bool) -> None:
        nonlocal im, ig
        before = (lambda x: x <= until) if inclusive else (lambda x: x < until)
        while True:
            m_ok = im < len(mag) and before(mag.t[im])
            g_ok = ig < len(gps) and before(gps.t[ig])
            if m_ok and (not g_ok or mag.t[im] <= gps.t[ig]):
                est.update_mag(float(mag.t[im]), mag.data[im].tolist())
                im += 1
            elif g_ok:
                est.update_gps(float(gps.t[ig]), gps.data[ig, :3].tolist(), gps.data[ig, 3:].tolist())
                ig += 1
            else:
                return

    rows = []
    for k, t in enumerate(imu.t.tolist()):
        feed_aux(t, inclusive=False)
        est.update_imu(t, imu.data[k, :3].tolist(), imu.data[k, 3:].tolist())
        feed_aux(t, inclusive=True)
        rows.append(est.output())
    for key in ("quat", "euler", "gyro_bias", "sigma"):
        assert same_bits(np.array([r[key] for r in rows]), batch[key]), key
    assert np.array_equal(np.array([r["flags"] for r in rows], dtype=np.uint32), batch["flags"])
