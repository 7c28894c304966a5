"""The car/flight simulator: determinism, exact self-consistency of the truth and the ideal sensors
(checked with independent computations: scipy rotations, a quaternion-exponential strapdown
integrator written here, numerical differentiation/integration), the scenario rules of
docs/simulator.md, and the statistics of the sensor error models."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from mpo_ahrs.sim import SCENARIOS, lla_to_ned, simulate, simulate_with_truth
from mpo_ahrs.sim.sensors import draw_vehicle

DEG = math.pi / 180.0
G = 9.80
M_N = np.array([26.4, 2.7, 39.9])


def c_nb(quat: np.ndarray) -> np.ndarray:
    """C_n^b (n, 3, 3) with scipy (scalar-last quaternions), independent of the simulator."""
    return Rotation.from_quat(np.roll(quat, -1, axis=1)).inv().as_matrix()


def to_body(quat: np.ndarray, v_n: np.ndarray) -> np.ndarray:
    return np.einsum("nij,nj->ni", c_nb(quat), np.broadcast_to(v_n, (len(quat), 3)))


def runs(mask: np.ndarray) -> list[tuple[int, int]]:
    """[start, stop) index ranges where mask is true."""
    edges = np.flatnonzero(np.diff(np.concatenate(([0], mask.astype(int), [0]))))
    return list(zip(edges[::2], edges[1::2]))


def horizontal_speed(vel: np.ndarray) -> np.ndarray:
    return np.hypot(vel[:, 0], vel[:, 1])


@pytest.fixture(scope="module")
def car_full():
    return simulate_with_truth("car", 3, ideal=True)


@pytest.fixture(scope="module")
def flight_full():
    return simulate_with_truth("flight", 3, ideal=True)


@pytest.fixture(scope="module")
def copter_full():
    return simulate_with_truth("multicopter", 3, ideal=True)


@pytest.fixture(scope="module", params=["car", "flight", "multicopter"])
def full(request, car_full, flight_full, copter_full):
    return {"car": car_full, "flight": flight_full, "multicopter": copter_full}[request.param]


# ----------------------------------------------------------------------------- determinism


def test_deterministic():
    a = simulate("car", 11, duration_s=60.0, reference="ins")
    b = simulate("car", 11, duration_s=60.0, reference="ins")
    for kind in ("imu", "mag", "gps", "ref"):
        np.testing.assert_array_equal(a[kind].t, b[kind].t)
        np.testing.assert_array_equal(a[kind].data, b[kind].data)
    assert a.meta == b.meta


VEHICLE_KEYS = ("hard_iron_uT", "soft_iron", "gyro_bias_turn_on_rad_s", "gyro_scale",
                "gyro_misalignment_rad", "accel_bias_turn_on_m_s2", "accel_scale",
                "accel_misalignment_rad")


def test_vehicle_seed_separates_vehicle_from_trajectory():
    a, ta = simulate_with_truth("flight", 1, vehicle_seed=7, duration_s=60.0)
    b, tb = simulate_with_truth("flight", 2, vehicle_seed=7, duration_s=60.0)
    c, tc = simulate_with_truth("flight", 1, vehicle_seed=8, duration_s=60.0)
    for key in VEHICLE_KEYS:
        assert a.meta[key] == b.meta[key]
        assert a.meta[key] != c.meta[key]
    assert a.meta["vehicle_seed"] == 7 and simulate("car", 5, duration_s=1.0).meta["vehicle_seed"] == 5
    # Different seed: different trajectory; same seed, other vehicle: the same trajectory.
    assert np.abs(ta.euler[:, 2] - tb.euler[:, 2]).max() > 0.1
    np.testing.assert_array_equal(ta.quat, tc.quat)
    np.testing.assert_array_equal(ta.pos_ned, tc.pos_ned)
    assert np.abs(a.gyro - c.gyro).max() > 1e-4


def test_trajectory_independent_of_rate():
    _, t100 = simulate_with_truth("flight", 4, duration_s=200.0, ideal=True)
    _, t50 = simulate_with_truth("flight", 4, duration_s=200.0, ideal=True, rate_hz=50.0)
    # The same trajectory up to discretisation (heading integration, smoothing windows).
    np.testing.assert_allclose(t50.quat, t100.quat[::2], atol=3e-3)
    np.testing.assert_allclose(t50.pos_ned, t100.pos_ned[::2], atol=2.0)  # << GPS noise


def test_bad_arguments():
    with pytest.raises(ValueError, match="unknown scenario"):
        simulate("boat", 0)
    with pytest.raises(ValueError, match="reference"):
        simulate("car", 0, duration_s=1.0, reference="vitans")
    with pytest.raises(ValueError, match="seed"):
        simulate("car", -1, duration_s=1.0)


# ----------------------------------------------------------------------------- exact truth


def strapdown(q0: np.ndarray, gyro: np.ndarray, dt: float) -> np.ndarray:
    """q[k+1] = q[k] ⊗ exp(omega[k] dt / 2), Hamilton, scalar first (independent of the simulator)."""
    out = np.empty((len(gyro) + 1, 4))
    w, x, y, z = (float(c) for c in q0)
    out[0] = (w, x, y, z)
    for k, (p, q, r) in enumerate(gyro.tolist()):
        angle = math.sqrt(p * p + q * q + r * r) * dt
        c = math.cos(0.5 * angle)
        s = math.sin(0.5 * angle) / angle * dt if angle > 0.0 else 0.5 * dt
        a, b, cc, d = c, s * p, s * q, s * r
        w, x, y, z = (w * a - x * b - y * cc - z * d, w * b + x * a + y * d - z * cc,
                      w * cc - x * d + y * a + z * b, w * d + x * cc - y * b + z * a)
        out[k + 1] = (w, x, y, z)
    return out


def test_strapdown_reproduces_truth(full):
    log, truth = full
    dt = 1.0 / log.meta["rate_hz"]
    # Gyro sample k covers the interval ending at t[k]: it carries quat[k-1] into quat[k].
    q = strapdown(truth.quat[0], log.gyro[1:], dt)
    err = (Rotation.from_quat(np.roll(q, -1, axis=1)).inv()
           * Rotation.from_quat(np.roll(truth.quat, -1, axis=1))).magnitude()
    assert err.max() < 1e-9
    np.testing.assert_array_equal(log.gyro, truth.omega_body)


def test_accelerometer_is_specific_force(full):
    log, truth = full
    dt = 1.0 / log.meta["rate_hz"]
    np.testing.assert_allclose(log.accel, to_body(truth.quat, truth.acc_ned - [0, 0, G]), atol=1e-9)
    # The acceleration is the derivative of the velocity (central differences: O(dt^2 v''')).
    a_fd = np.gradient(truth.vel_ned, dt, axis=0)
    f_fd = to_body(truth.quat, a_fd - [0, 0, G])
    assert np.abs(f_fd - log.accel)[1:-1].max() < 2e-3


def test_position_is_integral_of_velocity(full):
    log, truth = full
    dt = 1.0 / log.meta["rate_hz"]
    v = truth.vel_ned
    integral = np.vstack((np.zeros(3), np.cumsum(0.5 * (v[1:] + v[:-1]) * dt, axis=0)))
    assert np.abs(integral - truth.pos_ned).max() < 1e-3
    assert np.abs(truth.pos_ned).max() > 200.0  # a real trajectory, not a trivial one


def test_ideal_magnetometer_and_gps(full):
    log, truth = full
    np.testing.assert_allclose(log["mag"].data, to_body(truth.quat, M_N), atol=1e-9)
    np.testing.assert_array_equal(log["mag"].t, log.t_imu)
    gps = log["gps"]
    # IMU sample k is at (k + 1) / rate (the first gyro interval ends one sample in).
    idx = np.rint(gps.t * log.meta["rate_hz"]).astype(int) - 1
    np.testing.assert_allclose(lla_to_ned(gps.data[:, :3], log.meta["site"]), truth.pos_ned[idx], atol=1e-6)
    np.testing.assert_allclose(gps.data[:, 3:], truth.vel_ned[idx], atol=1e-9)
    np.testing.assert_array_equal(log["ref"].data, truth.quat)


def test_truth_euler_matches_quaternion(full):
    _, truth = full
    zyx = Rotation.from_quat(np.roll(truth.quat, -1, axis=1)).as_euler("ZYX")  # yaw, pitch, roll
    np.testing.assert_allclose(np.angle(np.exp(1j * (zyx[:, ::-1] - truth.euler))), 0.0, atol=1e-9)


def test_meta_conventions():
    car, flight = simulate("car", 0, duration_s=1.0), simulate("flight", 0, duration_s=1.0)
    assert car.meta["vehicle"] == "car" and car.meta["gps_course_is_heading"] is True
    assert flight.meta["vehicle"] == "flight" and flight.meta["gps_course_is_heading"] is False
    assert car.meta["declination_deg"] == pytest.approx(5.84, abs=0.01)
    assert np.linalg.norm(car.meta["earth_field_ned_uT"]) == pytest.approx(47.9, abs=0.1)
    assert car.meta["site"] == [38.08, 46.29, 1350.0]
    assert set(SCENARIOS) == {"car", "flight", "multicopter", "circles"}
    assert SCENARIOS["circles"].vehicle == "car" and SCENARIOS["circles"].gps_course_is_heading


# ----------------------------------------------------------------------------- car rules


def test_car_rules(car_full):
    log, truth = car_full
    dt = 1.0 / log.meta["rate_hz"]
    t, v = truth.t, truth.vel_ned
    speed = horizontal_speed(v)
    assert log.duration() == pytest.approx(1200.0, abs=0.02)
    # Rest at the start and two stops.
    rests = [(t[a], (b - a) * dt) for a, b in runs(speed < 1e-6)]
    assert rests[0][0] == t[0] and rests[0][1] >= 29.0
    assert len([r for r in rests[1:] if r[1] >= 19.0]) == 2
    # Heading: >= 10 full turns, both ways (>= 3 each).
    d = np.diff(np.unwrap(truth.euler[:, 2]))
    right, left = d[d > 0].sum() / (2 * np.pi), -d[d < 0].sum() / (2 * np.pi)
    assert right + left >= 10.0 and min(right, left) >= 3.0
    # Speed 8-30 m/s when moving (away from the rests: starting and braking take up to ~15 s).
    near_rest = np.convolve((speed < 1e-6).astype(float), np.ones(2 * int(15 / dt) + 1), "same") > 0
    assert speed.max() <= 30.0 + 1e-9 and speed[~near_rest].min() >= 8.0
    moving = speed > 1.0
    heading = np.arctan2(v[:, 1], v[:, 0])
    # No side slip: GPS course = heading.
    assert np.abs(np.angle(np.exp(1j * (heading - truth.euler[:, 2]))))[moving].max() < 1e-9
    a = truth.acc_ned
    along = (a[:, 0] * v[:, 0] + a[:, 1] * v[:, 1]) / np.maximum(speed, 1e-9)
    lateral = (v[:, 0] * a[:, 1] - v[:, 1] * a[:, 0]) / np.maximum(speed, 1e-9)
    assert np.abs(along).max() <= 3.0 and np.abs(lateral).max() <= 6.0
    assert np.abs(lateral).max() > 3.0  # the limits are used
    grade = -v[:, 2] / np.maximum(speed, 1e-9)
    assert np.abs(grade[moving]).max() <= 0.08 + 1e-6 and np.abs(grade[moving]).max() > 0.04
    assert np.degrees(np.abs(truth.euler[:, 0])).max() <= 3.0 + 0.4 * 6.0
    assert np.degrees(np.abs(truth.euler[:, 1])).max() <= np.degrees(np.arctan(0.08)) + 0.3 * 3.0
    # Curve radius >= 15 m; hairpins: >= 150 deg of heading within 200 m of road.
    yaw_rate = np.gradient(np.unwrap(truth.euler[:, 2]), dt)
    radius = speed / np.maximum(np.abs(yaw_rate), 1e-12)
    assert radius[moving].min() >= 14.0
    s = np.concatenate(([0.0], np.cumsum(0.5 * (speed[1:] + speed[:-1]) * dt)))
    yaw = np.unwrap(truth.euler[:, 2])
    ahead = np.minimum(np.searchsorted(s, s + 200.0), len(s) - 1)
    hairpins = runs(np.abs(yaw[ahead] - yaw) >= 150 * DEG)
    assert len(hairpins) >= 2
    # Straights of at least 100 m (yaw rate near zero).
    straight_lengths = [s[b - 1] - s[a] for a, b in runs(moving & (np.abs(yaw_rate) < 1e-4))]
    assert max(straight_lengths) >= 100.0


# ----------------------------------------------------------------------------- flight rules


def test_flight_rules(flight_full):
    log, truth = flight_full
    dt = 1.0 / log.meta["rate_hz"]
    t, v = truth.t, truth.vel_ned
    speed = horizontal_speed(v)
    roll, pitch = np.degrees(truth.euler[:, 0]), np.degrees(truth.euler[:, 1])
    assert log.duration() == pytest.approx(900.0, abs=0.02)
    # At rest, take-off roll on the ground, then climb.
    assert speed[t < 29.0].max() < 1e-6
    altitude = -truth.pos_ned[:, 2]
    lift_off = np.flatnonzero(altitude > 0.5)[0]
    assert 20.0 < speed[lift_off] < 35.0 and altitude[t < 30.0].max() < 1e-6
    assert altitude.max() > 200.0
    # Coordinated turns, 15-40 deg bank, both ways, held 10-60 s.
    turns = [(a, b) for a, b in runs(np.abs(roll) > 10.0) if (b - a) * dt > 8.0]
    assert len(turns) >= 4
    signs = {np.sign(roll[a]) for a, _ in turns}
    assert signs == {-1.0, 1.0}
    for a, b in turns:
        assert 15.0 <= np.median(np.abs(roll[a:b])) <= 40.0
        assert 10.0 <= (b - a) * dt <= 70.0
    assert np.abs(roll).max() <= 40.0
    assert np.abs(pitch).max() <= 12.0
    # Airspeed 35-55 m/s after the climb-out, wind 5-10 m/s (+gusts), crab angle.
    air_v = v - truth.wind_ned
    airspeed = np.linalg.norm(air_v, axis=1)
    np.testing.assert_allclose(airspeed, truth.airspeed, rtol=1e-6, atol=1e-6)
    assert airspeed[t > 200.0].min() >= 35.0 and airspeed[t > 200.0].max() <= 55.0
    high = altitude > 100.0
    wind = np.linalg.norm(truth.wind_ned[high], axis=1)
    assert 4.0 < np.median(wind) < 11.0
    crab = np.degrees(np.abs(np.angle(np.exp(1j * (np.arctan2(v[:, 1], v[:, 0]) - truth.euler[:, 2])))))
    assert np.median(crab[high]) > 1.0 and crab[high].max() <= 20.0
    # Coordination: bank = atan(V turn_rate / g); no lateral specific force (up to gusts and
    # turbulence) although the centripetal acceleration is large.
    in_turn = np.zeros(len(t), dtype=bool)
    for a, b in turns:
        in_turn[a + int(5 / dt):b - int(5 / dt)] = True
    turn_rate = np.gradient(np.unwrap(truth.euler[:, 2]), dt)
    bank = np.degrees(np.arctan(airspeed * turn_rate / G))
    assert np.median(np.abs(bank - roll)[in_turn]) < 1.0
    centripetal = np.abs(airspeed * turn_rate)[in_turn]
    assert np.median(np.abs(log.accel[in_turn, 1])) < 0.1 * np.median(centripetal)


# ----------------------------------------------------------------------------- sensor models


def test_multicopter_rules(copter_full):
    log, truth = copter_full
    assert log.meta["vehicle"] == "multicopter" and log.meta["gps_course_is_heading"] is False
    t, speed, yaw = truth.t, horizontal_speed(truth.vel_ned), np.unwrap(truth.euler[:, 2])
    height = -truth.pos_ned[:, 2]
    assert abs(height[0]) < 1e-6 and 10.0 <= height.max() <= 30.5 and height.min() > -0.5
    assert speed.max() < 8.5 and np.degrees(np.abs(truth.euler[:, :2])).max() < 30.0
    # It hovers and turns on the spot: stretches airborne, nearly still, while the yaw turns by 90 deg or more.
    still = (speed < 0.05) & (height > 5.0)
    edges = np.flatnonzero(np.diff(np.concatenate(([0], still.astype(int), [0]))))
    turns = [abs(yaw[b - 1] - yaw[a]) for a, b in zip(edges[::2], edges[1::2]) if t[b - 1] - t[a] > 3.0]
    assert turns and max(turns) > np.radians(90.0), turns
    # It flies sideways and backwards: the course is no heading.
    moving = speed > 1.5
    course = np.arctan2(truth.vel_ned[moving, 1], truth.vel_ned[moving, 0])
    off = np.degrees(np.abs(np.angle(np.exp(1j * (course - truth.euler[moving, 2])))))
    assert np.mean(off > 45.0) > 0.3 and off.max() > 120.0


def test_gyro_and_accel_noise_and_bias_at_rest():
    log, truth = simulate_with_truth("flight", 21, duration_s=29.0)  # at rest, no vibration
    rate = log.meta["rate_hz"]
    assert np.abs(truth.omega_body).max() < 1e-12
    gyro, accel = log.gyro, log.accel
    arw = 2.0 * DEG / 60.0
    np.testing.assert_allclose(gyro.std(axis=0), arw * np.sqrt(rate), rtol=0.1)
    # The mean is the turn-on bias, up to the in-run bias (0.007 deg/s) and the noise.
    np.testing.assert_allclose(gyro.mean(axis=0), log.meta["gyro_bias_turn_on_rad_s"], atol=6e-4)
    vrw = 0.2 / 60.0
    np.testing.assert_allclose(accel.std(axis=0), vrw * np.sqrt(rate), rtol=0.1)
    m = np.eye(3) + np.diag(log.meta["accel_scale"]) + np.array(log.meta["accel_misalignment_rad"])
    expected = m @ to_body(truth.quat[:1], [0.0, 0.0, -G])[0] + log.meta["accel_bias_turn_on_m_s2"]
    np.testing.assert_allclose(accel.mean(axis=0), expected, atol=1e-2)
    # Quantisation: 0.05 deg/s and 3.33 mg steps.
    np.testing.assert_allclose(gyro / (0.05 * DEG), np.rint(gyro / (0.05 * DEG)), atol=1e-6)
    np.testing.assert_allclose(accel / (3.33e-3 * G), np.rint(accel / (3.33e-3 * G)), atol=1e-6)


def test_gyro_scale_factor_and_saturation():
    log, truth = simulate_with_truth("flight", 22, duration_s=300.0, rate_hz=20.0)
    w = truth.omega_body
    meta = log.meta
    m = np.eye(3) + np.diag(meta["gyro_scale"]) + np.array(meta["gyro_misalignment_rad"])
    residual = log.gyro - w @ m.T - meta["gyro_bias_turn_on_rad_s"]
    # What is left is the in-run bias plus white noise: zero mean, ARW*sqrt(rate) spread.
    np.testing.assert_allclose(residual.std(axis=0), 2.0 * DEG / 60.0 * np.sqrt(20.0), rtol=0.1)
    assert np.abs(residual.mean(axis=0)).max() < 5e-4
    assert np.abs(log.gyro).max() <= 300.0 * DEG


def test_turn_on_and_magnetic_constants_distribution():
    draws = [draw_vehicle(np.random.default_rng(k), (5.0, 20.0), (3.0, 8.0)) for k in range(400)]
    gyro_b = np.array([d.gyro_bias_turn_on_rad_s for d in draws])
    accel_b = np.array([d.accel_bias_turn_on_m_s2 for d in draws])
    np.testing.assert_allclose(gyro_b.std(), 0.2 * DEG, rtol=0.1)
    np.testing.assert_allclose(accel_b.std(), 3e-3 * G, rtol=0.1)
    np.testing.assert_allclose(np.array([d.gyro_scale for d in draws]).std(), 0.003, rtol=0.1)
    mis = np.array([d.gyro_misalignment_rad for d in draws])
    np.testing.assert_allclose(mis[:, ~np.eye(3, dtype=bool)].std(), 0.05 * DEG, rtol=0.1)
    assert np.all(mis[:, np.eye(3, dtype=bool)] == 0.0)
    hard = np.abs(np.array([d.hard_iron_uT for d in draws]))
    assert hard.min() >= 5.0 and hard.max() <= 20.0
    soft = np.array([d.soft_iron for d in draws])
    np.testing.assert_array_equal(soft, np.transpose(soft, (0, 2, 1)))
    s = soft - np.eye(3)
    assert np.abs(s).max() <= 0.08 and np.abs(s).max() > 0.07
    assert np.linalg.eigvalsh(soft).min() > 0.0
    load = np.linalg.norm([d.electrical_load_uT for d in draws], axis=1)
    assert load.min() >= 3.0 and load.max() <= 8.0
    # The scenario ranges reach simulate.
    for name, (lo, hi) in (("car", (5.0, 20.0)), ("flight", (2.0, 8.0))):
        h = np.abs([simulate(name, 0, vehicle_seed=k, duration_s=0.1).meta["hard_iron_uT"] for k in range(5)])
        assert h.min() >= lo and h.max() <= hi


def test_magnetometer_without_distortion_is_field_plus_noise():
    log, truth = simulate_with_truth("flight", 23, duration_s=120.0, distortion=False)
    residual = log["mag"].data - to_body(truth.quat, M_N)
    assert np.abs(residual.mean(axis=0)).max() < 0.01
    np.testing.assert_allclose(residual.std(axis=0), 0.125, rtol=0.05)
    assert log.meta["hard_iron_uT"] == [0.0, 0.0, 0.0] and log.meta["soft_iron"] == np.eye(3).tolist()
    assert np.all(truth.mag_disturbance_body == 0.0)


@pytest.mark.parametrize("scenario", ["car", "flight"])
def test_magnetometer_distortion_model(scenario):
    log, truth = simulate_with_truth(scenario, 24, duration_s=600.0, rate_hz=20.0)
    meta = log.meta
    model = (to_body(truth.quat, M_N) @ np.array(meta["soft_iron"]).T + meta["hard_iron_uT"]
             + truth.mag_disturbance_body)
    residual = log["mag"].data - model
    np.testing.assert_allclose(residual.std(axis=0), 0.125, rtol=0.05)
    assert np.abs(residual.mean(axis=0)).max() < 0.02
    # Disturbances: only inside their intervals, of the scenario's size and length.
    intervals = truth.disturbance_intervals
    assert len(intervals) >= 1 and meta["mag_disturbance_intervals_s"] == [list(i) for i in intervals]
    size = np.linalg.norm(truth.mag_disturbance_body, axis=1)
    inside = np.zeros(len(size), dtype=bool)
    for start, end in intervals:
        inside |= (truth.t >= start) & (truth.t <= end)
        peak = size[(truth.t >= start) & (truth.t <= end)].max()
        if scenario == "car":
            assert 2.0 <= end - start <= 5.0 and 5.0 <= peak <= 15.0
        else:
            assert 30.0 <= end - start <= 120.0 and 3.0 <= peak <= 8.0
    assert np.all(size[~inside] == 0.0)


def test_car_engine_vibration():
    log = simulate("car", 25, duration_s=25.0)  # at rest, engine idling at 15 Hz
    rate = log.meta["rate_hz"]
    az = log.accel[:, 2] - log.accel[:, 2].mean()
    spectrum = np.abs(np.fft.rfft(az)) * 2.0 / len(az)
    freq = np.fft.rfftfreq(len(az), 1.0 / rate)
    assert freq[np.argmax(spectrum)] == pytest.approx(15.0, abs=0.5)
    assert 0.15 <= spectrum.max() <= 0.3


def test_gps_error_model():
    log, truth = simulate_with_truth("car", 26, rate_hz=10.0)
    gps = log["gps"]
    assert len(gps) == 1200 and np.all(np.diff(gps.t) == 1.0)
    idx = np.rint(gps.t * 10.0).astype(int) - 1  # IMU sample k is at (k + 1) / rate
    e_pos = lla_to_ned(gps.data[:, :3], log.meta["site"]) - truth.pos_ned[idx]
    e_vel = gps.data[:, 3:] - truth.vel_ned[idx]
    np.testing.assert_allclose(e_vel.std(axis=0), 0.1, rtol=0.15)
    # Successive differences: the white part (3 m, vertical 6 m) dominates, plus the small
    # increment of the 300 s Gauss-Markov bias (5 m, vertical 10 m).
    scale = np.array([1.0, 1.0, 2.0])
    expected = np.sqrt(2 * 9.0 + 2 * 25.0 * (1 - np.exp(-1 / 300.0))) * scale
    np.testing.assert_allclose(np.diff(e_pos, axis=0).std(axis=0), expected, rtol=0.1)
    # The bias makes the total error larger than the white noise alone.
    assert np.all(e_pos.std(axis=0) > 1.2 * 3.0 * scale)


def test_gps_outages_and_latency():
    log = simulate("car", 27, duration_s=200.0, rate_hz=10.0, gps_outages=[(100.0, 30.0)])
    t = log["gps"].t
    assert not np.any((t >= 100.0) & (t < 130.0)) and 99.0 in t and 130.0 in t and len(t) == 170
    log, truth = simulate_with_truth("car", 27, duration_s=200.0, rate_hz=10.0, ideal=True,
                                     gps_latency_s=0.5, gps_rate_hz=2.0)
    gps = log["gps"]
    idx = np.rint((gps.t - 0.5) * 10.0).astype(int) - 1  # IMU sample k is at (k + 1) / rate
    ok = idx >= 0
    np.testing.assert_allclose(lla_to_ned(gps.data[ok, :3], log.meta["site"]), truth.pos_ned[idx[ok]], atol=1e-6)
    np.testing.assert_allclose(gps.data[ok, 3:], truth.vel_ned[idx[ok]], atol=1e-9)
    assert log.meta["gps_latency_s"] == 0.5 and np.abs(truth.vel_ned).max() > 5.0


def test_reference_ins():
    log, truth = simulate_with_truth("flight", 28, duration_s=600.0, rate_hz=20.0, reference="ins")
    err = (Rotation.from_quat(np.roll(log["ref"].data, -1, axis=1))
           * Rotation.from_quat(np.roll(truth.quat, -1, axis=1)).inv()).as_rotvec()
    rms = np.degrees(np.sqrt((err**2).mean(axis=0)))
    assert np.all((rms > 0.03) & (rms < 0.15))
    # Slowly varying: sample-to-sample changes are far below the error itself.
    assert np.all(np.sqrt((np.diff(err, axis=0) ** 2).mean(axis=0)) < 0.1 * np.radians(rms))
