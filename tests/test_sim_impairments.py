"""The simulator's impairments: each generated signal against what was asked (seeded)."""

from __future__ import annotations

import numpy as np
import pytest

from mpo_ahrs.rotations import quat_to_dcm
from mpo_ahrs.sim import IMPAIRMENTS, Impairments, lla_to_ned, simulate, simulate_with_truth
from mpo_ahrs.sim.impairments import field_anomaly_ned
from mpo_ahrs.sim.scenarios import EARTH_FIELD_NED_UT, SITE

H = float(np.hypot(*EARTH_FIELD_NED_UT[:2]))
F = float(np.linalg.norm(EARTH_FIELD_NED_UT))


def _at(t_src, x, t):
    return np.column_stack([np.interp(t, t_src, x[:, k]) for k in range(x.shape[1])])


def test_no_impairment_is_the_nominal_run():
    a = simulate("car", 4, duration_s=120.0, rate_hz=20.0)
    b = simulate("car", 4, duration_s=120.0, rate_hz=20.0, impairments=Impairments())
    for kind in a.streams:
        np.testing.assert_array_equal(a[kind].data, b[kind].data)
        np.testing.assert_array_equal(a[kind].t, b[kind].t)
    assert b.meta["impairments"] == {}


def test_road_set_switches_every_impairment_on():
    road = IMPAIRMENTS["road"]
    assert road.hard_iron_ratio[1] == 2.0 and road.field_anomaly > 0 and not road.gps_velocity
    assert road.gps_speed_glitches and road.gps_position_jumps and road.gps_latency_s > 0 and road.imu_gaps
    log = simulate("car", 5, duration_s=300.0, rate_hz=20.0, impairments="road")
    assert log.meta["impairments"]["gps_velocity"] is False
    assert {e["kind"] for e in log.meta["gps_events"]} == {"glitch", "jump"}
    assert len(log.meta["imu_gaps_s"]) == road.imu_gaps


@pytest.mark.parametrize("bad", [dict(hard_iron_ratio=(2.0, 1.0)), dict(field_anomaly=-0.1), dict(imu_gaps=-1),
                                 dict(gps_jump_m=(0.0, 10.0)), dict(mag_rate_hz=0.0), dict(gps_latency_s=-1.0)])
def test_invalid_impairments_are_refused(bad):
    with pytest.raises(ValueError, match="impairment"):
        Impairments(**bad)


def test_unknown_impairment_set_is_refused():
    with pytest.raises(ValueError, match="unknown impairment set 'city'; known: none, road"):
        simulate("car", 0, duration_s=20.0, impairments="city")


def test_hard_iron_ratio_sets_the_horizontal_hard_iron():
    for seed in range(4):
        base = simulate("car", seed, duration_s=20.0, rate_hz=20.0)
        log, truth = simulate_with_truth("car", seed, duration_s=60.0, rate_hz=20.0,
                                         impairments=Impairments(hard_iron_ratio=(1.0, 2.0)))
        hard = np.array(log.meta["hard_iron_uT"])
        assert H <= np.hypot(*hard[:2]) <= 2.0 * H
        assert hard[2] == base.meta["hard_iron_uT"][2]  # the vertical part stays the vehicle's
        # What the magnetometer shows, with the field and the disturbances taken out, is that offset.
        soft = np.array(log.meta["soft_iron"])
        m_b = np.einsum("nji,j->ni", quat_to_dcm(truth.quat), EARTH_FIELD_NED_UT)
        residual = log["mag"].data - m_b @ soft.T - truth.mag_disturbance_body
        np.testing.assert_allclose(residual.mean(axis=0), hard, atol=0.05)
    exact = simulate("car", 1, duration_s=20.0, rate_hz=20.0, impairments=Impairments(hard_iron_ratio=(2.0, 2.0)))
    assert np.hypot(*exact.meta["hard_iron_uT"][:2]) == pytest.approx(2.0 * H)


def test_field_anomaly_statistics_along_a_drive():
    sigma = 0.25
    imp = Impairments(field_anomaly=sigma, field_anomaly_length_m=20.0)
    log, truth = simulate_with_truth("car", 11, rate_hz=10.0, impairments=imp)
    _, plain = simulate_with_truth("car", 11, rate_hz=10.0)
    delta_b = truth.mag_disturbance_body - plain.mag_disturbance_body
    delta_n = np.einsum("nij,nj->ni", quat_to_dcm(truth.quat), delta_b)
    moving = np.linalg.norm(truth.vel_ned, axis=1) > 1.0
    std = delta_n[moving].std(axis=0)
    assert np.all(np.abs(std / (sigma * F) - 1.0) < 0.35), std / (sigma * F)
    # The norm of the field varies by about +-50 % (two standard deviations of 25 %).
    rel = np.linalg.norm(EARTH_FIELD_NED_UT + delta_n[moving], axis=1) / F - 1.0
    lo, hi = np.percentile(rel, [2.5, 97.5])
    assert -0.7 < lo < -0.3 and 0.3 < hi < 0.8, (lo, hi)


def test_field_anomaly_correlation_length_and_decay_with_height():
    length = 25.0
    x = np.arange(0.0, 20000.0, 2.5)
    pos = np.column_stack((x, np.zeros_like(x), np.zeros_like(x)))
    # One realisation's correlation scatters by about 1/sqrt(2 x 64 features): average 4 x 3 of them.
    fields = [field_anomaly_ned(np.random.default_rng(s), pos, np.zeros(len(x)), 10.0, length) for s in range(4)]
    for lag_m, expected in ((0.5 * length, np.exp(-0.125)), (length, np.exp(-0.5)), (4 * length, 0.0)):
        k = int(lag_m / 2.5)
        corr = np.mean([np.corrcoef(f[:-k, j], f[k:, j])[0, 1] for f in fields for j in range(3)])
        assert abs(corr - expected) < 0.08, (lag_m, corr, expected)
    d = fields[0]
    # A potential field seen from above: each wavenumber k decays as exp(-|k| h), which leaves an RMS
    # of about L / (2 h) of the ground's at a height h of many correlation lengths L (0.05 at 10 L).
    high = field_anomaly_ned(np.random.default_rng(0), pos, np.full(len(x), 10 * length), 10.0, length)
    ratio = np.sqrt(np.mean(high**2) / np.mean(d**2))
    assert 0.01 < ratio < 0.1, ratio


def test_flight_leaves_the_ground_anomaly_behind():
    _, truth = simulate_with_truth("flight", 2, rate_hz=10.0, impairments=Impairments(field_anomaly=0.25))
    _, plain = simulate_with_truth("flight", 2, rate_hz=10.0)
    delta = np.linalg.norm(truth.mag_disturbance_body - plain.mag_disturbance_body, axis=1)
    height = -truth.pos_ned[:, 2]
    assert np.sqrt(np.mean(delta[height < 1.0] ** 2)) > 5.0
    assert np.sqrt(np.mean(delta[height > 300.0] ** 2)) < 1.0  # about L / (2 h) = 3 % of the 12 uT


def test_position_only_gps_velocity_errors():
    imp = Impairments(gps_velocity=False, gps_position_white_m=1.0)
    log, truth = simulate_with_truth("car", 8, rate_hz=10.0, impairments=imp)
    g = log["gps"]
    assert log.meta["gps_velocity"].startswith("derived from the positions")
    err = g.data[:, 3:5] - _at(truth.t, truth.vel_ned, g.t)[:, :2]
    # White 1 m positions differenced over 2 s: about 0.71 m/s per axis, plus the chord over the curves.
    assert 0.6 < err.std(axis=0).min() and err.std(axis=0).max() < 1.0, err.std(axis=0)
    assert np.abs(err.mean(axis=0)).max() < 0.1
    nominal = simulate("car", 8, rate_hz=10.0)
    np.testing.assert_array_equal(g.t, nominal["gps"].t)


def test_speed_glitches_and_position_jumps():
    imp = Impairments(gps_speed_glitches=3, gps_position_jumps=3)
    log, truth = simulate_with_truth("car", 9, rate_hz=10.0, impairments=imp)
    g = log["gps"]
    events = log.meta["gps_events"]
    assert sorted(e["kind"] for e in events) == ["glitch"] * 3 + ["jump"] * 3
    vel_err = np.linalg.norm(g.data[:, 3:5] - _at(truth.t, truth.vel_ned, g.t)[:, :2], axis=1)
    pos_err = np.linalg.norm(lla_to_ned(g.data[:, :3], SITE)[:, :2] - _at(truth.t, truth.pos_ned, g.t)[:, :2], axis=1)
    in_any = np.zeros(len(g.t), dtype=bool)
    for e in events:
        on = (g.t >= e["start_s"]) & (g.t < e["end_s"])
        assert on.any()
        in_any |= on
        size = np.linalg.norm(e["vector_ned"])
        if e["kind"] == "glitch":
            assert 40.0 <= size <= 70.0
            assert np.all(np.abs(vel_err[on] - size) < 1.0)
        else:
            assert 20.0 <= size <= 80.0
            assert np.all(vel_err[on] < 1.0)
            assert np.all(pos_err[on] > size - 30.0)
    assert vel_err[~in_any].max() < 1.0


def test_latency_from_the_impairments_and_its_override():
    log, truth = simulate_with_truth("car", 3, duration_s=200.0, rate_hz=10.0, ideal=True,
                                     impairments=Impairments(gps_latency_s=0.3))
    g = log["gps"]
    moving = np.linalg.norm(g.data[:, 3:5], axis=1) > 5.0
    np.testing.assert_allclose(g.data[moving, 3:5], _at(truth.t, truth.vel_ned, g.t[moving] - 0.3)[:, :2], atol=0.05)
    assert log.meta["gps_latency_s"] == 0.3
    assert simulate("car", 3, duration_s=20.0, rate_hz=10.0, gps_latency_s=0.0,
                    impairments=Impairments(gps_latency_s=0.3)).meta["gps_latency_s"] == 0.0


def test_imu_logging_gaps():
    imp = Impairments(imu_gaps=5, imu_gap_s=(0.2, 0.6))
    log = simulate("car", 6, duration_s=600.0, rate_hz=100.0, impairments=imp)
    gaps = log.meta["imu_gaps_s"]
    assert len(gaps) == 5
    for kind in ("imu", "mag"):
        dt = np.diff(log[kind].t)
        big = dt > 0.015
        assert np.count_nonzero(big) == 5
        measured = dt[big] - 0.01  # samples missing between the two kept ones
        np.testing.assert_allclose(measured, [b - a for a, b in gaps], atol=0.011)
        assert np.all((measured > 0.19) & (measured < 0.62))
    assert len(log["ref"]) == 60000  # the reference keeps every sample


def test_magnetometer_at_its_own_rate():
    log, truth = simulate_with_truth("car", 2, duration_s=100.0, rate_hz=100.0, ideal=True,
                                     impairments=Impairments(mag_rate_hz=25.0))
    m = log["mag"]
    np.testing.assert_allclose(np.diff(m.t), 0.04, atol=1e-9)
    assert log.meta["mag_rate_hz"] == 25.0 and len(log["imu"]) == 10000
    # At the common instants the interpolated attitude is the truth: the ideal field is exact.
    idx = np.searchsorted(truth.t, m.t)
    np.testing.assert_allclose(truth.t[idx], m.t, atol=1e-9)
    expected = np.einsum("nji,j->ni", quat_to_dcm(truth.quat[idx]), EARTH_FIELD_NED_UT)
    np.testing.assert_allclose(m.data, expected, atol=1e-9)
    # Between IMU instants (mag at 30 Hz) it is the attitude interpolated there, to well below the noise.
    odd = simulate("car", 2, duration_s=100.0, rate_hz=100.0, ideal=True, impairments=Impairments(mag_rate_hz=30.0))
    assert len(odd["mag"]) == 3000


@pytest.mark.parametrize("rate", [100.0, 250.0, 1000.0])
def test_imu_rate_option_keeps_the_trajectory(rate):
    log, truth = simulate_with_truth("flight", 4, duration_s=60.0, rate_hz=rate)
    assert np.median(np.diff(log["imu"].t)) == pytest.approx(1.0 / rate)
    _, base = simulate_with_truth("flight", 4, duration_s=60.0, rate_hz=100.0)
    np.testing.assert_allclose(np.interp(base.t, truth.t, truth.pos_ned[:, 0]), base.pos_ned[:, 0], atol=0.1)  # the smoothing windows are in samples


def test_circles_drive_is_the_same_car_turning_four_times():
    log, truth = simulate_with_truth("circles", 5, rate_hz=20.0)
    car = simulate("car", 5, duration_s=20.0, rate_hz=20.0)
    assert log.meta["hard_iron_uT"] == car.meta["hard_iron_uT"]
    turned = np.unwrap(truth.euler[:, 2])
    assert abs(turned[-1] - turned[0]) == pytest.approx(4 * 2 * np.pi, rel=1e-3)
    speed = np.linalg.norm(truth.vel_ned, axis=1)
    assert 3.0 <= speed.max() <= 5.0 and speed[0] == pytest.approx(0.0, abs=1e-6)


def test_cli_simulate_takes_the_impairments_and_the_magnetometer_rate(tmp_path):
    from mpo_ahrs.cli import main
    from mpo_ahrs.io import read_log

    out = tmp_path / "run.h5"
    assert main(["simulate", "car", "--seed", "2", "--duration", "150", "--rate", "50", "--mag-rate", "20",
                 "--impairments", "road", "-o", str(out)]) == 0
    log = read_log(out, max_gap_s=1.0)
    assert log.meta["impairments"] == {**IMPAIRMENTS["road"].to_meta(), "mag_rate_hz": 20.0}
    assert np.median(np.diff(log["mag"].t)) == pytest.approx(0.05)
    assert log.meta["gps_velocity"].startswith("derived")
