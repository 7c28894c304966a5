"""Streaming estimation: ``estimate_file`` in small chunks equals ``estimate`` in memory, bit for bit.

The long-log benchmark (``bench/stream_memory.py``) shows the same on 24 hours at 1 kHz; here a
2-minute simulated car run, with chunks small enough (777 samples over all streams) that chunk
boundaries fall between the IMU, magnetometer, GPS and reference samples many times.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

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

    assert set(streamed.streams) == {"est", "ref"}
    for kind in ("est", "ref"):
        assert same_bits(streamed[kind].t, memory[kind].t), kind
        assert same_bits(streamed[kind].data, memory[kind].data), kind
    assert same_bits(streamed["est"].t, car_log["imu"].t)  # one row per IMU sample, none dropped
    assert counts == res.flag_counts()
    # The run did aid with every sensor (so the chunk boundaries cut through real updates).
    for flag in ("ACCEL_USED", "MAG_USED", "COURSE_USED", "GPS_ACCEL_USED"):
        assert counts[flag] > 0, flag
    assert streamed.meta["estimator"] == "ekf"
