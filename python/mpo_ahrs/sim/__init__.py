"""Simulator of the car and flight tests of the paper: exact truth plus ADIS16407-class
IMU, magnetometer with vehicle distortion, Garmin GPS 35-class receiver and an optional
Vitans-like reference INS. Frames NED / body FRD, quaternions body->NED, SI units, field in uT.

``simulate(scenario, seed, ...) -> SensorLog``; ``simulate_with_truth(...) -> (SensorLog, Truth)``.
Each run is deterministic in (scenario, seed, vehicle_seed, options): every random source has its
own ``numpy.random.default_rng([seed, scenario code, stream])`` sub-stream, and the vehicle
constants come from ``vehicle_seed`` only.

Truth. The attitude is a smooth function of time (Z-Y-X Euler angles from the trajectory rules)
sampled at the IMU instants t_k = k / rate_hz. The NED velocity is a quintic interpolating spline
through smooth samples; the true acceleration is its derivative and the position (from the site,
the start point) its antiderivative, so all three are exactly consistent, also between samples
(GPS fixes and latency sample the same spline).

Ideal sensors (``ideal=True``): gyro sample k is the constant body rate that rotates q_k into
q_{k+1} over dt, omega_k = 2 log(q_k* ⊗ q_{k+1}) / dt, so exact strapdown integration reproduces
the truth to round-off; accelerometer f_b = C_n^b (a_n - g_n), g_n = (0, 0, 9.80); magnetometer
C_n^b m_n, m_n = (26.4, 2.7, 39.9) uT (declination 5.84 deg); GPS = truth.

Sensor errors (otherwise): gyro (I + diag(scale) + misalignment) omega + turn-on bias (0.2 deg/s)
+ Gauss-Markov bias (0.007 deg/s, 100 s) + ARW 2 deg/sqrt(h), clipped at 300 deg/s, 0.05 deg/s
LSB; accelerometer likewise (turn-on 3 mg, GM 0.2 mg / 100 s, VRW 0.2 m/s/sqrt(h), +-18 g,
3.33 mg LSB), plus engine vibration in the car (15-40 Hz, 0.2-0.5 m/s^2, rising with speed);
magnetometer soft_iron @ (C_n^b m_n) + hard_iron + disturbance + 0.125 uT noise, 0.05 uT LSB,
with hard iron 5-20 uT (car) / 2-8 uT (flight) per axis and soft iron I + S, S symmetric,
|S_ij| <= 0.08; disturbances: car road anomalies 5-15 uT for 2-5 s (a few per run), aircraft
electrical load 3-8 uT switched on for 30-120 s (twice per 900 s). GPS at gps_rate_hz: position
bias Gauss-Markov 5 m / 300 s + white 3 m horizontal (vertical twice), velocity white 0.1 m/s,
optional latency and outages; lat/lon from NED by ``ned_to_lla`` (tangent plane at the site).

Scenarios. ``car`` (1200 s): 30 s at rest, two 20 s stops, straights 100-800 m, curves of
radius 30-400 m, hairpins >= 150 deg at 15-30 m, >= 10 full turns (>= 3 each way), grade <= 8 %,
bank <= 3 deg, 8-30 m/s, |a_long| <= 3, |a_lat| <= 6 m/s^2, body roll -0.4 deg and pitch
+0.3 deg per m/s^2, no side slip. ``flight`` (900 s): 30 s at rest, take-off roll, climb-out,
coordinated turns at 15-40 deg bank both ways held 10-60 s, climbs and descents (|pitch| <= 12
deg), cruise 40-52 m/s, wind 5-10 m/s with gusts (GPS course = heading + crab), light turbulence
(roll/pitch rate noise 3/2 deg/s, 1 Hz). Shorter ``duration_s`` keep the rules that fit.

Impairments (``impairments=``, ``mpo_ahrs.sim.impairments``; all off by default, ``"road"`` all
on): a hard iron up to twice the horizontal field, spatial field anomalies along the path, a
position-only GPS (velocity derived from positions), GPS speed glitches and position jumps, GPS
latency, logging gaps in the IMU stream and the magnetometer at its own rate.
"""

from .geodesy import lla_to_ned, ned_to_lla
from .impairments import IMPAIRMENTS, Impairments
from .scenarios import SCENARIOS, ScenarioSpec, Truth, simulate, simulate_with_truth
from .sensors import VehicleConstants

__all__ = ["IMPAIRMENTS", "Impairments", "SCENARIOS", "ScenarioSpec", "Truth", "VehicleConstants", "simulate",
           "simulate_with_truth", "ned_to_lla", "lla_to_ned"]
