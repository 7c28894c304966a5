"""Sensor error models: ADIS16405/16407-class IMU and magnetometer, vehicle magnetic distortion,
Garmin GPS 35-class receiver, and a Vitans-like reference INS, as in the paper's tests.

Every function is deterministic given its ``numpy.random.Generator``; the caller gives each sensor
its own sub-stream so that switching one error source on or off leaves the others unchanged.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from scipy.signal import lfilter

from ..rotations import quat_multiply
from ._quat import quat_exp

DEG = np.pi / 180.0
G0 = 9.80  #: gravity of the scenarios, m/s^2
MG = 1e-3 * G0  #: one milli-g in m/s^2

# Gyroscope (rad/s unless noted).
GYRO_ARW = 2.0 * DEG / 60.0  #: angle random walk, rad/sqrt(s) (2 deg/sqrt(h))
GYRO_BIAS_INSTABILITY = 0.007 * DEG  #: Gauss-Markov sigma
GYRO_BIAS_TAU_S = 100.0
GYRO_TURN_ON_SIGMA = 0.2 * DEG
GYRO_SCALE_SIGMA = 0.003
GYRO_MISALIGN_SIGMA = 0.05 * DEG  #: rad, per off-diagonal element
GYRO_RANGE = 300.0 * DEG
GYRO_LSB = 0.05 * DEG
# Accelerometer (m/s^2 unless noted). Scale factor and misalignment as for the gyroscope; the LSB
# is the family's datasheet figure (3.33 mg), which the paper does not list.
ACCEL_VRW = 0.2 / 60.0  #: velocity random walk, m/s/sqrt(s) (0.2 m/s/sqrt(h))
ACCEL_BIAS_INSTABILITY = 0.2 * MG
ACCEL_BIAS_TAU_S = 100.0
ACCEL_TURN_ON_SIGMA = 3.0 * MG
ACCEL_SCALE_SIGMA = 0.003
ACCEL_MISALIGN_SIGMA = 0.05 * DEG
ACCEL_RANGE = 18.0 * G0
ACCEL_LSB = 3.33 * MG
# Magnetometer (uT).
MAG_NOISE = 0.125
MAG_LSB = 0.05
SOFT_IRON_MAX = 0.08
# GPS.
GPS_H_BIAS_SIGMA, GPS_H_BIAS_TAU_S, GPS_H_WHITE = 5.0, 300.0, 3.0  #: m, s, m (vertical: x2)
GPS_VEL_WHITE = 0.1  #: m/s per axis
# Reference INS attitude error: slowly varying, per axis.
REF_SIGMA, REF_TAU_S = 0.075 * DEG, 60.0


@dataclass(frozen=True)
class VehicleConstants:
    """Per-vehicle (per ``vehicle_seed``) sensor and magnetic constants, SI units, body FRD.

    gyro measured = (I + diag(gyro_scale) + gyro_misalignment) @ omega + turn-on bias + ...;
    likewise the accelerometer; magnetometer measured = soft_iron @ (C_n^b m_n) + hard_iron + ...
    ``electrical_load_uT`` is the body-frame field of the aircraft's switched electrical load (zero
    for the car).
    """

    hard_iron_uT: np.ndarray
    soft_iron: np.ndarray
    gyro_bias_turn_on_rad_s: np.ndarray
    gyro_scale: np.ndarray
    gyro_misalignment_rad: np.ndarray
    accel_bias_turn_on_m_s2: np.ndarray
    accel_scale: np.ndarray
    accel_misalignment_rad: np.ndarray
    electrical_load_uT: np.ndarray

    def to_meta(self) -> dict[str, list]:
        return {name: np.asarray(value).tolist() for name, value in self.__dict__.items()}

    @staticmethod
    def ideal() -> "VehicleConstants":
        z = np.zeros(3)
        return VehicleConstants(z, np.eye(3), z, z, np.zeros((3, 3)), z, z, np.zeros((3, 3)), z)

    def without_distortion(self) -> "VehicleConstants":
        return VehicleConstants(
            np.zeros(3), np.eye(3), self.gyro_bias_turn_on_rad_s, self.gyro_scale,
            self.gyro_misalignment_rad, self.accel_bias_turn_on_m_s2, self.accel_scale,
            self.accel_misalignment_rad, np.zeros(3),
        )


def _off_diagonal(rng: np.random.Generator, sigma: float) -> np.ndarray:
    m = rng.normal(0.0, sigma, (3, 3))
    np.fill_diagonal(m, 0.0)
    return m


def draw_vehicle(rng: np.random.Generator, hard_iron_range_uT: tuple[float, float],
                 electrical_load_range_uT: tuple[float, float]) -> VehicleConstants:
    """Draw one vehicle's constants (hard iron per axis uniform in the range with a random sign;
    soft iron I + S, S symmetric with entries uniform in [-0.08, 0.08], hence positive definite)."""
    lo, hi = hard_iron_range_uT
    hard = rng.uniform(lo, hi, 3) * rng.choice([-1.0, 1.0], 3)
    s = rng.uniform(-SOFT_IRON_MAX, SOFT_IRON_MAX, (3, 3))
    soft = np.eye(3) + np.triu(s) + np.triu(s, 1).T
    gyro_bias = rng.normal(0.0, GYRO_TURN_ON_SIGMA, 3)
    gyro_scale = rng.normal(0.0, GYRO_SCALE_SIGMA, 3)
    gyro_mis = _off_diagonal(rng, GYRO_MISALIGN_SIGMA)
    accel_bias = rng.normal(0.0, ACCEL_TURN_ON_SIGMA, 3)
    accel_scale = rng.normal(0.0, ACCEL_SCALE_SIGMA, 3)
    accel_mis = _off_diagonal(rng, ACCEL_MISALIGN_SIGMA)
    direction = rng.normal(size=3)
    load = rng.uniform(*electrical_load_range_uT) * direction / np.linalg.norm(direction)
    return VehicleConstants(hard, soft, gyro_bias, gyro_scale, gyro_mis, accel_bias, accel_scale,
                            accel_mis, load)


def gauss_markov(rng: np.random.Generator, n: int, sigma: np.ndarray | float, tau_s: float,
                 dt: float, dims: int = 3) -> np.ndarray:
    """Stationary first-order Gauss-Markov process, (n, dims), std ``sigma`` and correlation time
    ``tau_s``: x[k+1] = phi x[k] + sqrt(1 - phi^2) sigma w[k], x[0] drawn from the stationary law."""
    sigma = np.broadcast_to(np.asarray(sigma, dtype=float), (dims,))
    phi = np.exp(-dt / tau_s)
    x_prev = rng.normal(0.0, 1.0, dims)
    w = rng.normal(0.0, 1.0, (n, dims))
    unit = lfilter([np.sqrt(1.0 - phi * phi)], [1.0, -phi], w, axis=0, zi=(phi * x_prev)[None, :])[0]
    return unit * sigma


def _quantise(x: np.ndarray, lsb: float) -> np.ndarray:
    return np.round(x / lsb) * lsb


def _sensor_matrix(scale: np.ndarray, misalignment: np.ndarray) -> np.ndarray:
    return np.eye(3) + np.diag(scale) + misalignment


def gyro_measurements(rng: np.random.Generator, omega: np.ndarray, dt: float,
                      vehicle: VehicleConstants) -> np.ndarray:
    """Gyroscope output (n, 3) rad/s from the true body rates: scale/misalignment, turn-on bias,
    Gauss-Markov in-run bias, angle random walk, saturation, quantisation."""
    n = len(omega)
    m = omega @ _sensor_matrix(vehicle.gyro_scale, vehicle.gyro_misalignment_rad).T
    m += vehicle.gyro_bias_turn_on_rad_s
    m += gauss_markov(rng, n, GYRO_BIAS_INSTABILITY, GYRO_BIAS_TAU_S, dt)
    m += rng.normal(0.0, GYRO_ARW / np.sqrt(dt), (n, 3))
    return _quantise(np.clip(m, -GYRO_RANGE, GYRO_RANGE), GYRO_LSB)


def accel_measurements(rng: np.random.Generator, f_b: np.ndarray, dt: float,
                       vehicle: VehicleConstants) -> np.ndarray:
    """Accelerometer output (n, 3) m/s^2 from the sensed specific force (including vibration)."""
    n = len(f_b)
    m = f_b @ _sensor_matrix(vehicle.accel_scale, vehicle.accel_misalignment_rad).T
    m += vehicle.accel_bias_turn_on_m_s2
    m += gauss_markov(rng, n, ACCEL_BIAS_INSTABILITY, ACCEL_BIAS_TAU_S, dt)
    m += rng.normal(0.0, ACCEL_VRW / np.sqrt(dt), (n, 3))
    return _quantise(np.clip(m, -ACCEL_RANGE, ACCEL_RANGE), ACCEL_LSB)


def mag_measurements(rng: np.random.Generator, m_b: np.ndarray, disturbance_b: np.ndarray,
                     vehicle: VehicleConstants) -> np.ndarray:
    """Magnetometer output (n, 3) uT: soft_iron @ m_b + hard_iron + disturbance + noise, quantised."""
    m = m_b @ vehicle.soft_iron.T + vehicle.hard_iron_uT + disturbance_b
    m += rng.normal(0.0, MAG_NOISE, m.shape)
    return _quantise(m, MAG_LSB)


def gps_errors(rng: np.random.Generator, n: int, dt: float,
               white_m: float = GPS_H_WHITE) -> tuple[np.ndarray, np.ndarray]:
    """GPS position error NED (n, 3) m (Gauss-Markov bias + white of ``white_m`` horizontal,
    vertical twice the horizontal) and velocity error NED (n, 3) m/s (white)."""
    scale = np.array([1.0, 1.0, 2.0])
    pos = gauss_markov(rng, n, GPS_H_BIAS_SIGMA * scale, GPS_H_BIAS_TAU_S, dt)
    pos += rng.normal(0.0, 1.0, (n, 3)) * (white_m * scale)
    vel = rng.normal(0.0, GPS_VEL_WHITE, (n, 3))
    return pos, vel


def reference_ins(rng: np.random.Generator, quat: np.ndarray, dt: float) -> np.ndarray:
    """A Vitans-like reference attitude: the truth rotated by a slowly varying small navigation-
    frame error (Gauss-Markov per axis, sigma 0.075 deg, 60 s)."""
    err = gauss_markov(rng, len(quat), REF_SIGMA, REF_TAU_S, dt)
    return quat_multiply(quat_exp(err), quat)


# Car engine vibration on the accelerometer: frequency and amplitude grow with speed (engine speed).
VIB_FREQ_HZ = (15.0, 40.0)  #: idle, at 30 m/s
VIB_IDLE_AMPL = (0.2, 0.25)  #: m/s^2, dominant (vertical) axis
VIB_TOP_AMPL = (0.4, 0.5)
VIB_AXIS_WEIGHTS = np.array([0.5, 0.3, 1.0])
VIB_TOP_SPEED = 30.0
# Magnetic disturbances.
ROAD_EVENTS_PER_1200_S = (3, 6)  #: passing trucks, bridges: a few per car run
ROAD_EVENT_S, ROAD_EVENT_UT, ROAD_EVENT_RAMP_S = (2.0, 5.0), (5.0, 15.0), 0.3
LOAD_EVENTS_PER_900_S = 2  #: electrical load switched on, then off
LOAD_EVENT_S = (30.0, 120.0)


def engine_vibration(rng: np.random.Generator, t: np.ndarray, speed: np.ndarray) -> np.ndarray:
    """Engine vibration (n, 3) m/s^2 in the body frame: 15 Hz / 0.2 m/s^2 at idle up to 40 Hz /
    0.5 m/s^2 at speed, mostly vertical. A disturbance of the sensor, not part of the trajectory
    (its displacement is below a millimetre)."""
    x = np.clip(speed / VIB_TOP_SPEED, 0.0, 1.0)
    freq = VIB_FREQ_HZ[0] + (VIB_FREQ_HZ[1] - VIB_FREQ_HZ[0]) * x
    idle, top = rng.uniform(*VIB_IDLE_AMPL), rng.uniform(*VIB_TOP_AMPL)
    amplitude = idle + (top - idle) * x
    phase = 2.0 * np.pi * np.cumsum(freq) * (t[1] - t[0])
    return amplitude[:, None] * VIB_AXIS_WEIGHTS * np.sin(phase[:, None] + rng.uniform(0, 2 * np.pi, 3))


def _event_intervals(rng: np.random.Generator, count: int, lo: float, hi: float,
                     length_s: tuple[float, float] | list[tuple[float, float]]) -> list[tuple[float, float]]:
    """``count`` non-overlapping intervals in [lo, hi], one placed at random in each equal slot;
    ``length_s`` the range of their lengths (s), or one range per interval."""
    if count <= 0 or hi <= lo:
        return []
    ranges = length_s if isinstance(length_s, list) else [length_s] * count
    slot = (hi - lo) / count
    out = []
    for k in range(count):
        length = min(rng.uniform(*ranges[k]), 0.8 * slot)
        start = lo + k * slot + rng.uniform(0.0, slot - length)
        out.append((float(start), float(start + length)))
    return out


def road_disturbances(rng: np.random.Generator, t: np.ndarray,
                      c_nb_apply: Callable[[np.ndarray], np.ndarray], duration_s: float,
                      first_s: float) -> tuple[np.ndarray, list[tuple[float, float]]]:
    """Transient field anomalies along the road (a passing truck, a bridge): each a fixed NED
    vector of 5-15 uT for 2-5 s with short cosine ramps, seen in the body frame. ``c_nb_apply``
    maps (n, 3) NED vectors to body. Returns the body-frame disturbance (n, 3) uT and intervals."""
    lo, hi = ROAD_EVENTS_PER_1200_S
    count = int(round(rng.integers(lo, hi + 1) * duration_s / 1200.0))
    intervals = _event_intervals(rng, count, first_s, duration_s - 1.0, ROAD_EVENT_S)
    field_n = np.zeros((len(t), 3))
    for start, end in intervals:
        direction = rng.normal(size=3)
        vec = rng.uniform(*ROAD_EVENT_UT) * direction / np.linalg.norm(direction)
        edge = np.clip(np.minimum(t - start, end - t) / ROAD_EVENT_RAMP_S, 0.0, 1.0)
        field_n += (0.5 - 0.5 * np.cos(np.pi * edge))[:, None] * vec
    return c_nb_apply(field_n), intervals


def load_disturbances(rng: np.random.Generator, t: np.ndarray, load_b: np.ndarray,
                      duration_s: float, first_s: float) -> tuple[np.ndarray, list[tuple[float, float]]]:
    """The aircraft's electrical load: its body-frame field (a vehicle constant) switched on for
    30-120 s, twice per 900 s. Returns the disturbance (n, 3) uT and the on intervals."""
    count = int(round(LOAD_EVENTS_PER_900_S * duration_s / 900.0))
    intervals = _event_intervals(rng, count, first_s, duration_s - 1.0, LOAD_EVENT_S)
    on = np.zeros(len(t))
    for start, end in intervals:
        on[(t >= start) & (t < end)] = 1.0
    return on[:, None] * load_b, intervals
