"""GPS as it comes: a position-only receiver whose velocity the core derives (and whose position
jumps it rejects), and fixes that describe the vehicle some time before their stamp. Simulated
runs on tuning seeds (0-99); the held-out figures are `mpo-ahrs bench road`'s."""

from __future__ import annotations

import copy
from dataclasses import replace

import numpy as np
import pytest

from mpo_ahrs import FLAGS
from mpo_ahrs.estimate import estimate
from mpo_ahrs.evaluate import attitude_errors
from mpo_ahrs.sim import Impairments, simulate

POSITION_ONLY = Impairments(gps_velocity=False, gps_position_white_m=1.0)


def _errors(log, name: str, settings: dict | None = None) -> dict[str, float]:
    _, res = estimate(log, name, settings or {})
    err = attitude_errors(res.t, res.quat, log["ref"].t, log["ref"].data, skip_s=120)
    return {a: float(np.mean(np.abs(err.angle(a)))) for a in ("roll", "pitch", "yaw")}


@pytest.fixture(scope="module")
def position_only_car():
    return simulate("car", 5, duration_s=300, impairments=POSITION_ONLY)


@pytest.mark.parametrize("name", ["ekf", "eskf"])
def test_the_velocity_of_a_position_only_receiver_is_derived_inside(position_only_car, name: str) -> None:
    # The log's velocity columns (the reader's central differences) are not read: replaced by
    # zeros, the estimate does not change by a bit.
    assert position_only_car.meta["gps_position_only"]
    blanked = copy.deepcopy(position_only_car)
    blanked.streams["gps"].data[:, 3:] = 0.0
    _, a = estimate(position_only_car, name)
    _, b = estimate(blanked, name)
    assert np.array_equal(a.quat, b.quat) and np.array_equal(a.flags, b.flags)
    # And it is a velocity: the heading follows the course (distorted, uncalibrated magnetometer).
    assert _errors(position_only_car, name)["yaw"] < 3.0


def test_position_jumps_are_rejected_and_nothing_else(position_only_car) -> None:
    # Multipath jumps of 20-80 m held for 5-30 s: each rejected where it starts and ends, and no
    # other fix of the drive (the position noise alone is never taken for a jump).
    log = simulate("car", 5, duration_s=300, impairments=Impairments(
        gps_velocity=False, gps_position_white_m=1.0, gps_position_jumps=3, gps_jump_m=(40.0, 80.0)))
    _, res = estimate(log, "ekf")
    rejected = res.t[(res.flags & FLAGS["GPS_REJECTED"]) != 0]
    edges = np.array([e[k] for e in log.meta["gps_events"] for k in ("start_s", "end_s")])
    assert len(edges) == 6
    near = np.abs(rejected[:, None] - edges[None, :]).min(axis=1) <= 2.0
    assert near.all(), rejected[~near]
    hit = np.abs(edges[:, None] - rejected[None, :]).min(axis=1) <= 2.0
    assert hit.all(), edges[~hit]
    _, clean = estimate(position_only_car, "ekf")
    assert not np.any(clean.flags & FLAGS["GPS_REJECTED"])


@pytest.mark.parametrize("name", ["ekf", "mpo"])
def test_position_only_gps_does_not_wreck_the_flight_euler_filters(name: str) -> None:
    log = simulate("flight", 3, duration_s=400, impairments=POSITION_ONLY)
    e = _errors(log, name)
    assert e["roll"] < 1.0 and e["pitch"] < 1.0, e


def test_a_late_fix_is_compared_with_the_estimate_at_its_time() -> None:
    # Fixes 0.5 s late: the log says so (gps_latency_s), and the ESKF, which follows the course
    # closely, holds the heading better knowing it.
    log = simulate("car", 5, duration_s=300, distortion=False, gps_latency_s=0.5)
    assert log.meta["gps_latency_s"] == 0.5
    known = _errors(log, "eskf")["yaw"]
    ignored = _errors(log, "eskf", {"gps_latency": 0.0})["yaw"]
    assert known < 0.7 * ignored, (known, ignored)


def _excursion(log, name: str, event: dict) -> float:
    """The largest |roll| or |pitch| error (deg) from the start of ``event`` to 30 s after its end."""
    _, res = estimate(log, name)
    err = attitude_errors(res.t, res.quat, log["ref"].t, log["ref"].data, skip_s=0)
    w = (err.t >= event["start_s"]) & (err.t <= event["end_s"] + 30.0)
    return float(max(np.abs(err.roll[w]).max(), np.abs(err.pitch[w]).max()))


def _with_and_without(kind: str, seed: int):
    imp = Impairments(gps_velocity=False, gps_position_white_m=1.0, gps_latency_s=0.3,
                      gps_speed_glitches=int(kind == "glitch"), gps_position_jumps=int(kind == "jump"),
                      gps_glitch_speed=(50.0, 60.0), gps_glitch_s=(2.0, 3.0), first_event_s=60.0)
    log = simulate("car", seed, duration_s=150, impairments=imp)
    clean = simulate("car", seed, duration_s=150, impairments=replace(imp, gps_speed_glitches=0, gps_position_jumps=0))
    return log, clean


@pytest.fixture(scope="module")
def jumped_drive():
    return _with_and_without("jump", 3)


@pytest.mark.parametrize("name", ["ekf", "mpo", "eskf", "esmpo"])
def test_a_position_jump_moves_no_roll_or_pitch(jumped_drive, name: str) -> None:
    # A multipath jump of 20-80 m for 5-30 s on a position-only receiver: the fixes at its edges
    # are rejected and no velocity is derived across them, so the roll and pitch from its start
    # to 30 s after its end are what they are without it. (Before: the positions after each edge
    # were differenced from the edge itself and the GPS went stale meanwhile; the ESKF's
    # excursion was 8.0 deg against 3.6 deg without the jump, the ESMPO's 5.9 against 2.2.)
    log, clean = jumped_drive
    event = log.meta["gps_events"][0]
    assert event["kind"] == "jump"
    got, without = _excursion(log, name, event), _excursion(clean, name, event)
    assert got <= without + 0.5, f"{name}: {got:.2f} deg with the jump, {without:.2f} without"
