"""Validation: each check fails on the bad input it targets, with a precise message."""

from __future__ import annotations

import copy
import math
import re

import numpy as np
import pytest

from mpo_ahrs.log import LogError, SensorLog
from mpo_ahrs.validate import G0, ChunkValidator, validate_log


def _unit_quats(rng: np.random.Generator, n: int) -> np.ndarray:
    q = rng.normal(size=(n, 4))
    return q / np.linalg.norm(q, axis=1, keepdims=True)


def rest_log(seed: int = 0, n: int = 2000) -> SensorLog:
    """A plausible multi-rate log of a vehicle at rest: IMU/ref/est 100 Hz, mag 50 Hz, GPS 1 Hz."""
    rng = np.random.default_rng(seed)
    log = SensorLog(meta={"vehicle": "car"})
    t = np.arange(n) * 0.01
    gyro = rng.normal(0.0, 0.01, (n, 3))
    accel = rng.normal(0.0, 0.05, (n, 3)) + [0.0, 0.0, -G0]
    log.add("imu", t, np.hstack([gyro, accel]))
    tm = np.arange(n // 2) * 0.02 + 0.005
    log.add("mag", tm, rng.normal(0.0, 0.3, (len(tm), 3)) + [20.0, 1.0, 44.0])
    tg = np.arange(int(t[-1]) + 1) * 1.0
    lla = np.column_stack(
        [
            47.3 + 1e-6 * rng.normal(size=len(tg)),
            8.5 + 1e-6 * rng.normal(size=len(tg)),
            500 + rng.normal(size=len(tg)),
        ]
    )
    log.add("gps", tg, np.hstack([lla, rng.normal(0.0, 0.1, (len(tg), 3))]))
    log.add("ref", t.copy(), _unit_quats(rng, n))
    log.add("est", t.copy(), np.hstack([_unit_quats(rng, n), rng.normal(0.0, 1e-3, (n, 3))]))
    return log


def locate(kind: str, i: int) -> str:
    """A stand-in for a file's locator, distinct per stream so that messages can be checked."""
    return f"line {10 * i + len(kind)}"


def expect_error(log: SensorLog, *patterns: str, **kwargs) -> str:
    with pytest.raises(LogError) as info:
        validate_log(log, "run7.csv", locate, **kwargs)
    message = str(info.value)
    for pattern in patterns:
        assert re.search(pattern, message), f"{pattern!r} not in: {message}"
    return message


def test_good_log_passes_unchanged():
    log = rest_log()
    before = copy.deepcopy(log)
    assert validate_log(log, "run7.csv", locate) is log
    for kind, stream in before.streams.items():
        assert np.array_equal(log[kind].t, stream.t) and np.array_equal(log[kind].data, stream.data)
    assert log.meta == before.meta


@pytest.mark.parametrize("duplicate", [False, True])
def test_timestamps_not_increasing_name_both_samples(duplicate: bool):
    log = rest_log()
    t = log["imu"].t
    t[1234] = t[1233] if duplicate else t[1233] - 0.005
    word = "duplicates" if duplicate else "goes back before"
    expect_error(
        log,
        r"^run7\.csv: stream 'imu' sample 1234 \(line 12343\), column 'time'",
        word,
        r"sample 1233 \(line 12333\)",
        "strictly increasing",
    )


def test_every_step_back_is_counted():
    log = rest_log()
    log["mag"].t[[100, 500, 900]] = log["mag"].t[[99, 499, 899]]
    expect_error(log, "stream 'mag' sample 100", "3 such steps")


def test_gap_threshold_is_ten_median_intervals_with_a_one_second_floor():
    # 100 Hz: the median interval is 0.01 s, so the floor of 1 s applies.
    for gap, ok in ((0.95, True), (1.05, False)):
        log = rest_log()
        log["imu"].t[800:] += gap - 0.01
        if ok:
            validate_log(log, "run7.csv", locate)
        else:
            expect_error(
                log, "stream 'imu' sample 800", r"gap of 1\.05 s after sample 799", "max_gap_s="
            )
    # 50 Hz magnetometer thinned to 5 Hz: 10 x 0.2 s = 2 s.
    for gap, ok in ((1.9, True), (2.1, False)):
        log = rest_log()
        t = log["mag"].t[::10].copy()
        t[30:] += gap - 0.2
        log.add("mag", t, log["mag"].data[::10])
        if ok:
            validate_log(log)
        else:
            expect_error(log, "stream 'mag' sample 30", "gap of 2.1 s", r"= 2 s")


def test_gaps_of_slow_streams_and_accepted_gaps():
    log = rest_log()
    log["gps"].t[10:] += 30.0  # a 30 s outage of a 1 Hz GPS: not checked by default
    validate_log(log)
    log["imu"].t[1500:] += 3.0
    expect_error(log, "stream 'imu' sample 1500", "gap of 3.01 s")
    validate_log(log, max_gap_s=40.0)  # accepts both
    validate_log(log, max_gap_s=math.inf)
    # An explicit max_gap_s applies to every stream, slow ones included.
    expect_error(log, "stream 'gps' sample 10", "gap of 31 s", r"max_gap_s = 5\.0 s", max_gap_s=5.0)


@pytest.mark.parametrize(
    "kind,row,col,value,column",
    [
        ("imu", 700, 2, np.nan, "gyro_z"),
        ("gps", 3, 4, np.inf, "vel_e"),
        ("ref", 0, 0, -np.inf, "ref_qw"),
        ("mag", 999, 1, np.nan, "mag_y"),
    ],
)
def test_non_finite_values_name_stream_column_sample(kind, row, col, value, column):
    log = rest_log()
    log[kind].data[row, col] = value
    expect_error(
        log,
        rf"stream '{kind}' sample {row} \(line {10 * row + len(kind)}\), "
        rf"column '{column}'",
        "non-finite",
        "drop the invalid samples",
    )


def test_non_finite_timestamp():
    log = rest_log()
    log["imu"].t[5] = np.nan
    expect_error(log, r"stream 'imu' sample 5 \(line 53\), column 'time'", "nan")


def test_required_stream():
    log = rest_log()
    del log.streams["imu"]
    expect_error(log, "required stream 'imu' is missing", "gyro_x")
    log.add("imu", np.empty(0), np.empty((0, 6)))
    expect_error(log, "required stream 'imu' has no samples")
    validate_log(log, required=())  # an estimator-output log without IMU is fine when asked


def test_accelerometer_in_g():
    log = rest_log()
    log["imu"].data[:, 3:6] /= G0
    expect_error(
        log, "stream 'imu'", "accel", "median specific-force norm", "looks like g", r"accel_x \[g\]"
    )


def test_accelerometer_wrong_scale_is_not_called_g():
    log = rest_log()
    log["imu"].data[:, 3:6] *= 10.0
    message = expect_error(
        log, "median specific-force norm over 2000 samples is 98", "between 4 and 20 m/s"
    )
    assert "looks like g" not in message


def test_gyro_in_deg_per_s():
    log = rest_log()
    log["imu"].data[:, 2] += 3.0  # a 3 rad/s spin, written in deg/s below
    log["imu"].data[:, 0:3] = np.rad2deg(log["imu"].data[:, 0:3])
    peak = int(np.argmax(np.abs(log["imu"].data[:, 0:3])) // 3)
    expect_error(
        log,
        rf"stream 'imu' sample {peak} .*column 'gyro_z'",
        "above 35 rad/s",
        "looks like deg/s",
        r"gyro_x \[deg/s\]",
    )


def test_gyro_far_too_large_is_not_called_deg_per_s():
    log = rest_log()
    log["imu"].data[77, 1] = 3000.0  # 3000/57.3 = 52 rad/s: not plausible in deg/s either
    message = expect_error(log, r"sample 77 .*column 'gyro_y'", r"\|rate\| = 3000")
    assert "looks like deg/s" not in message


def test_gyro_in_deg_per_s_below_the_range_check_is_caught_by_the_magnetometer(tmp_path, capsys):
    """A car's rates (below 1 rad/s) in deg/s stay below the 35 rad/s range check; the field's
    rotation, 1/57.3 of the reported one, gives them away. The rad/s log passes."""
    from mpo_ahrs.cli import main
    from mpo_ahrs.io import write_log
    from mpo_ahrs.sim import simulate

    log = simulate("car", 2, duration_s=300.0)
    assert np.max(np.abs(np.rad2deg(log["imu"].data[:, 0:3]))) < 35.0
    validate_log(log, "run7.csv", locate)
    # The scale estimate is independent of a hard-iron offset (the simulated car has one).
    assert np.linalg.norm(log.meta["hard_iron_uT"]) > 5.0
    degs = SensorLog(dict(log.streams), dict(log.meta))
    degs.add("imu", log["imu"].t, np.hstack([np.rad2deg(log.gyro), log.accel]))
    expect_error(degs, r"stream 'imu' sample \d+ \(line \d+\), column 'gyro_x..gyro_z'", r"scale 0\.017",
                 "looks like deg/s", r"gyro_x \[deg/s\]")
    # The command line names the file and line.
    path = tmp_path / "degs.csv"
    write_log(degs, path)
    assert main(["estimate", str(path), "-q", "-o", str(tmp_path / "est.csv")]) == 2
    err = capsys.readouterr().err
    assert re.search(r"degs\.csv: stream 'imu' sample \d+ \(line \d+\), column 'gyro_x..gyro_z'", err), err
    assert "looks like deg/s" in err


@pytest.mark.parametrize(
    "col,value,ok",
    [
        (0, 90.0, True),
        (0, -90.0, True),
        (0, 90.5, False),
        (0, 473000000.0, False),
        (1, -180.0, True),
        (1, 359.99, True),
        (1, 360.0, False),
        (1, -180.1, False),
    ],
)
def test_gps_latitude_longitude_ranges(col, value, ok):
    log = rest_log()
    log["gps"].data[7, col] = value
    if ok:
        validate_log(log)
        return
    message = expect_error(
        log, rf"stream 'gps' sample 7 .*column '{['lat', 'lon'][col]}'", "outside", "degrees"
    )
    assert ("1e7" in message) == (abs(value) > 1e6)


def test_gps_speed():
    log = rest_log()
    log["gps"].data[12, 3:6] = [300.0, 0.0, 0.0]
    validate_log(log)
    log["gps"].data[12, 3:6] = [300.0, 0.0, 265.0]  # 400.2 m/s
    expect_error(log, r"stream 'gps' sample 12 .*vel_n\.\.vel_d", "speed 400.2", "cm/s")


@pytest.mark.parametrize("kind", ["ref", "est"])
def test_quaternion_norm(kind):
    log = rest_log()
    log[kind].data[300, 0:4] *= 1.0 + 5e-4
    validate_log(log)
    log[kind].data[301, 0:4] *= 1.0 + 2e-3
    expect_error(
        log,
        rf"stream '{kind}' sample 301 \(line {3010 + len(kind)}\)",
        "quaternion norm 1.002",
        "unit quaternions",
    )


@pytest.mark.parametrize(
    "scale,hint",
    [(0.01, "looks like gauss"), (1000.0, "looks like nT"), (30.0, "check the magnetometer")],
)
def test_magnetometer_units(scale, hint):
    log = rest_log()
    log["mag"].data *= scale
    expect_error(log, "stream 'mag'", "median field norm", "expected between 1 and 1000 uT", hint)


def test_several_problems_are_reported_together():
    log = rest_log()
    log["imu"].data[:, 3:6] /= G0
    log["gps"].data[2, 0] = 100.0
    expect_error(log, "^run7.csv: 2 problems", "looks like g", "column 'lat'")


def _split(log: SensorLog, cuts: dict[str, int]) -> tuple[SensorLog, SensorLog]:
    first = SensorLog({k: s.slice(0, cuts[k]) for k, s in log.streams.items()}, log.meta)
    second = SensorLog({k: s.slice(cuts[k], len(s)) for k, s in log.streams.items()})
    return first, second


def test_chunks_of_a_good_log_pass():
    log = rest_log()
    validator = ChunkValidator("big.h5")
    for chunk in _split(log, {"imu": 1000, "mag": 500, "gps": 10, "ref": 1000, "est": 0}):
        assert validator.check(chunk, locate) is chunk
    validator.finish()


def test_timestamps_going_back_across_a_chunk_boundary():
    log = rest_log()
    first, second = _split(log, {"imu": 1000, "mag": 500, "gps": 10, "ref": 1000, "est": 1000})
    second["imu"].t[0] = first["imu"].t[-1] - 0.02
    validator = ChunkValidator("big.h5")
    validator.check(first, locate)
    with pytest.raises(
        LogError,
        match=r"big\.h5: stream 'imu' sample 1000 \(line 10003\), "
        r"column 'time'.* goes back before sample 999 \(line 9993\)",
    ):
        validator.check(second, locate)


def test_gap_across_a_chunk_boundary():
    log = rest_log()
    first, second = _split(log, {"imu": 1000, "mag": 500, "gps": 10, "ref": 1000, "est": 1000})
    second["imu"].t[:] += 2.0
    validator = ChunkValidator("big.h5")
    validator.check(first, locate)
    with pytest.raises(
        LogError, match=r"stream 'imu' sample 1000 .*gap of 2.01 s after sample 999"
    ):
        validator.check(second, locate)
    # The same boundary is fine when gaps of that size are accepted.
    validator = ChunkValidator("big.h5", max_gap_s=2.5)
    validator.check(first)
    validator.check(second)


def test_required_stream_empty_in_every_chunk():
    log = rest_log()
    first, second = _split(log, {"imu": 0, "mag": 500, "gps": 10, "ref": 1000, "est": 1000})
    second.streams["imu"] = second["imu"].slice(0, 0)
    validator = ChunkValidator("big.h5")
    validator.check(first)
    validator.check(second)  # each chunk may lack samples of a stream...
    with pytest.raises(LogError, match="required stream 'imu' has no samples"):
        validator.finish()  # ...but not the whole log
