"""The scenario registry and the simulation entry points ``simulate`` / ``simulate_with_truth``."""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from ..evaluate import interpolate_quat
from ..log import SensorLog
from ..rotations import wrap_pi
from ._quat import body_rates, nav_to_body
from .geodesy import ned_to_lla, velocity_from_positions
from .impairments import (
    Impairments, field_anomaly_ned, gps_glitches, imu_gap_mask, resolve_impairments, scaled_hard_iron,
)
from .sensors import (
    G0, GPS_H_WHITE, VehicleConstants, accel_measurements, draw_vehicle, engine_vibration, gps_errors,
    gyro_measurements, load_disturbances, mag_measurements, reference_ins, road_disturbances,
)
from .trajectory import (
    CAR_REST_START_S, CIRCLES_REST_S, COPTER_REST_S, car_kinematics, circles_kinematics, flight_kinematics,
    multicopter_kinematics,
)

SITE = (38.08, 46.29, 1350.0)  #: latitude deg, longitude deg, altitude m (near Tabriz)
EARTH_FIELD_NED_UT = np.array([26.4, 2.7, 39.9])
DECLINATION_DEG = math.degrees(math.atan2(EARTH_FIELD_NED_UT[1], EARTH_FIELD_NED_UT[0]))
GRAVITY_NED = np.array([0.0, 0.0, G0])

# Sub-stream ids of numpy.random.default_rng([seed, scenario code, stream]).
_TRAJECTORY, _GYRO, _ACCEL, _MAG, _GPS, _REF, _DISTURBANCE, _VIBRATION, _VEHICLE = range(1, 10)
_HARD_IRON, _ANOMALY, _GPS_GLITCH, _IMU_GAP = range(10, 14)


@dataclass(frozen=True)
class ScenarioSpec:
    """A scenario family: the paper's car or flight test."""

    name: str
    code: int  #: part of every random stream's seed, so car and flight seeds are unrelated
    vehicle: str
    default_duration_s: float
    gps_course_is_heading: bool
    hard_iron_range_uT: tuple[float, float]
    electrical_load_range_uT: tuple[float, float]
    engine_vibration: bool
    description: str


SCENARIOS: dict[str, ScenarioSpec] = {
    "car": ScenarioSpec(
        "car", 1, "car", 1200.0, True, (5.0, 20.0), (0.0, 0.0), True,
        "mountain roads: 30 s at rest, two 20 s stops, straights, curves and hairpins (>= 10 "
        "turns both ways), grade <= 8 %, 8-30 m/s, engine vibration, transient magnetic anomalies",
    ),
    "flight": ScenarioSpec(
        "flight", 2, "flight", 900.0, False, (2.0, 8.0), (3.0, 8.0), False,
        "light aircraft: take-off roll, climb, coordinated turns 15-40 deg both ways, climbs and "
        "descents, 35-55 m/s, wind 5-10 m/s with gusts (crab), turbulence, electrical-load field",
    ),
    "multicopter": ScenarioSpec(
        "multicopter", 4, "multicopter", 600.0, False, (2.0, 8.0), (3.0, 8.0), False,
        "multicopter: 20 s at rest, vertical take-off to 10-30 m, hovers turning on the spot 90-270 deg, "
        "translations at 2-8 m/s in directions apart from the heading (sideways, backwards), landing; the tilt "
        "the thrust needs (rotor drag included), motor-current field",
    ),
    "circles": ScenarioSpec(
        "circles", 3, "car", 95.0, True, (5.0, 20.0), (0.0, 0.0), True,
        "a car's calibration drive: 10 s at rest, then four full circles one way at 3-5 m/s, stopping at "
        "the end; level ground, engine vibration, transient magnetic anomalies",
    ),
}


@dataclass
class Truth:
    """The exact simulated state at the IMU timestamps ``t`` (s), NED / body FRD, SI units.

    ``quat`` body->NED (n, 4); ``euler`` roll, pitch, yaw (rad, yaw wrapped to (-pi, pi]);
    ``pos_ned`` m from the site (the start); ``vel_ned`` m/s, ``acc_ned`` m/s^2; ``omega_body``
    rad/s, the ideal gyro (sample k rotates quat[k-1] into quat[k]: the interval ending at t[k]);
    ``wind_ned`` m/s (air mass velocity; zero for the car); ``airspeed`` m/s (car: speed);
    ``mag_disturbance_body`` uT, the field added to the Earth field at the magnetometer (transient
    road anomalies, electrical load, spatial field anomalies); ``disturbance_intervals`` (start s,
    end s) of the transient and electrical-load disturbances.
    """

    t: np.ndarray
    quat: np.ndarray
    euler: np.ndarray
    pos_ned: np.ndarray
    vel_ned: np.ndarray
    acc_ned: np.ndarray
    omega_body: np.ndarray
    wind_ned: np.ndarray
    airspeed: np.ndarray
    mag_disturbance_body: np.ndarray
    disturbance_intervals: list[tuple[float, float]]


def _check_args(seed: int, vehicle_seed: int, rate_hz: float, gps_rate_hz: float,
                duration_s: float, reference: str) -> None:
    for name, value in (("seed", seed), ("vehicle_seed", vehicle_seed)):
        if not isinstance(value, (int, np.integer)) or value < 0:
            raise ValueError(f"{name} must be a non-negative integer, got {value!r}")
    if not rate_hz > 0 or not gps_rate_hz > 0:
        raise ValueError(f"rates must be positive, got rate_hz={rate_hz}, gps_rate_hz={gps_rate_hz}")
    if not round(duration_s * rate_hz) >= 8:  # the quintic velocity spline needs a few knots
        raise ValueError(f"duration_s={duration_s} gives fewer than 8 IMU samples at {rate_hz} Hz")
    if reference not in ("truth", "ins"):
        raise ValueError(f"reference must be 'truth' or 'ins', got {reference!r}")


def simulate_with_truth(
    scenario: str,
    seed: int,
    *,
    vehicle_seed: int | None = None,
    rate_hz: float = 100.0,
    gps_rate_hz: float = 1.0,
    duration_s: float | None = None,
    distortion: bool = True,
    ideal: bool = False,
    reference: str = "truth",
    gps_outages: list[tuple[float, float]] | None = None,
    gps_latency_s: float | None = None,
    impairments: Impairments | str | None = None,
) -> tuple[SensorLog, Truth]:
    """Simulate one run of ``scenario`` (a name of ``SCENARIOS``); see ``simulate`` for the arguments.

    Returns the sensor log and the exact truth at the IMU timestamps.
    """
    vehicle_seed = seed if vehicle_seed is None else vehicle_seed
    spec = SCENARIOS.get(scenario)
    if spec is None:
        raise ValueError(f"unknown scenario {scenario!r}; known: {', '.join(SCENARIOS)}")
    duration = spec.default_duration_s if duration_s is None else float(duration_s)
    _check_args(seed, vehicle_seed, rate_hz, gps_rate_hz, duration, reference)
    imp = resolve_impairments(impairments)
    if gps_latency_s is not None:
        imp = replace(imp, gps_latency_s=gps_latency_s)  # validated there

    def rng(stream: int) -> np.random.Generator:
        return np.random.default_rng([int(seed), spec.code, stream])

    dt = 1.0 / rate_hz
    n = int(round(duration * rate_hz))
    t_all = np.arange(n + 1) * dt
    if spec.name == "car":
        kin = car_kinematics(rng(_TRAJECTORY), t_all, duration, spec.default_duration_s)
    elif spec.name == "circles":
        kin = circles_kinematics(rng(_TRAJECTORY), t_all, duration)
    elif spec.name == "multicopter":
        kin = multicopter_kinematics(rng(_TRAJECTORY), t_all, duration)
    else:
        kin = flight_kinematics(rng(_TRAJECTORY), t_all, duration)
    # Output samples 1..n: gyro sample k is the rate over the interval that ends at t[k], the
    # convention of real IMUs (and of the estimators), which integrate it into sample k.
    t, q = t_all[1:], kin.quat[1:]
    omega = body_rates(kin.quat, dt)
    f_b = nav_to_body(q, kin.acc[1:] - GRAVITY_NED)
    # The magnetometer at its own rate samples the attitude between IMU instants.
    if imp.mag_rate_hz is None:
        t_mag, q_mag = t, q
    else:
        t_mag = np.arange(int(math.ceil(t[0] * imp.mag_rate_hz - 1e-9)),
                          int(math.floor(t[-1] * imp.mag_rate_hz + 1e-9)) + 1) / imp.mag_rate_hz
        q_mag = interpolate_quat(t, q, t_mag)

    # The vehicle's constants follow its kind: a car's calibration drive (circles) and its road
    # drive with the same vehicle_seed are the same car.
    vehicle_code = SCENARIOS[spec.vehicle].code
    drawn = draw_vehicle(np.random.default_rng([int(vehicle_seed), vehicle_code, _VEHICLE]),
                         spec.hard_iron_range_uT, spec.electrical_load_range_uT)
    disturbed = distortion and not ideal
    if disturbed and imp.hard_iron_ratio is not None:
        drawn = scaled_hard_iron(np.random.default_rng([int(vehicle_seed), vehicle_code, _HARD_IRON]), drawn,
                                 imp.hard_iron_ratio, float(np.hypot(*EARTH_FIELD_NED_UT[:2])))
    vehicle = VehicleConstants.ideal() if ideal else drawn if distortion else drawn.without_distortion()

    def disturbance_at(tt: np.ndarray, qq: np.ndarray) -> tuple[np.ndarray, list[tuple[float, float]]]:
        """The field (body, uT) added to the Earth field at the instants tt, attitudes qq."""
        if not disturbed:
            return np.zeros((len(tt), 3)), []
        if spec.vehicle == "car":
            first = (CAR_REST_START_S if spec.name == "car" else CIRCLES_REST_S) + 5.0
            field, intervals = road_disturbances(rng(_DISTURBANCE), tt, lambda v: nav_to_body(qq, v), duration, first)
        else:
            # Switched on only once airborne (an aircraft's take-off and climb-out take about 100 s).
            first = COPTER_REST_S + 10.0 if spec.name == "multicopter" else 120.0
            field, intervals = load_disturbances(rng(_DISTURBANCE), tt, vehicle.electrical_load_uT, duration, first)
        if imp.field_anomaly > 0.0:
            pos = kin.pos_spline(tt)
            height = np.zeros(len(tt)) if spec.vehicle == "car" else -pos[:, 2]
            field = field + nav_to_body(qq, field_anomaly_ned(
                rng(_ANOMALY), pos, height, imp.field_anomaly * float(np.linalg.norm(EARTH_FIELD_NED_UT)),
                imp.field_anomaly_length_m))
        return field, intervals

    disturbance, intervals = disturbance_at(t, q)
    mag_disturbance = disturbance if t_mag is t else disturbance_at(t_mag, q_mag)[0]
    m_b = nav_to_body(q_mag, EARTH_FIELD_NED_UT)
    if ideal:
        gyro, accel, mag = omega, f_b, m_b
    else:
        sensed = f_b + (engine_vibration(rng(_VIBRATION), t, kin.speed[1:]) if spec.engine_vibration else 0.0)
        gyro = gyro_measurements(rng(_GYRO), omega, dt, vehicle)
        accel = accel_measurements(rng(_ACCEL), sensed, dt, vehicle)
        mag = mag_measurements(rng(_MAG), m_b, mag_disturbance, vehicle)

    # GPS: fixes at multiples of 1/gps_rate_hz within the IMU span, of the state latency earlier.
    t_gps = np.arange(int(math.ceil(t[0] * gps_rate_hz - 1e-9)),
                      int(math.floor(t[-1] * gps_rate_hz + 1e-9)) + 1) / gps_rate_hz
    t_fix = np.clip(t_gps - imp.gps_latency_s, 0.0, None)
    pos_gps, vel_gps = kin.pos_spline(t_fix), kin.vel_spline(t_fix)
    gps_events: list[dict] = []
    if not ideal:
        e_pos, e_vel = gps_errors(rng(_GPS), len(t_gps), 1.0 / gps_rate_hz,
                                  GPS_H_WHITE if imp.gps_position_white_m is None else imp.gps_position_white_m)
        g_pos, g_vel, gps_events = gps_glitches(rng(_GPS_GLITCH), t_fix, imp, duration)
        pos_gps, vel_gps = pos_gps + e_pos + g_pos, vel_gps + e_vel + g_vel
    keep = np.ones(len(t_gps), dtype=bool)
    for start, length in gps_outages or []:
        keep &= ~((t_gps >= start) & (t_gps < start + length))
    gps = np.hstack((ned_to_lla(pos_gps, SITE), vel_gps))[keep]
    t_gps = t_gps[keep]
    if not imp.gps_velocity:
        # A position-only receiver: the velocity the readers derive for a real GGA log.
        gps[:, 3:] = velocity_from_positions(t_gps, gps[:, :3])
    keep_imu, imu_gaps = imu_gap_mask(rng(_IMU_GAP), t, imp, duration)
    keep_mag = imu_gap_mask(rng(_IMU_GAP), t_mag, imp, duration)[0]

    ref = q if reference == "truth" else reference_ins(rng(_REF), q, dt)
    log = SensorLog(meta={
        "vehicle": spec.vehicle,
        "gps_course_is_heading": spec.gps_course_is_heading,
        "declination_deg": DECLINATION_DEG,
        "earth_field_ned_uT": EARTH_FIELD_NED_UT.tolist(),
        "site": list(SITE),
        "gravity_m_s2": G0,
        "source": f"sim:{scenario}:seed={seed}:vehicle_seed={vehicle_seed}",
        "scenario": scenario,
        "seed": int(seed),
        "vehicle_seed": int(vehicle_seed),
        "rate_hz": float(rate_hz),
        "gps_rate_hz": float(gps_rate_hz),
        "gps_latency_s": float(imp.gps_latency_s),
        **({} if imp.gps_velocity else {"gps_velocity": "derived from the positions (central differences)",
                                          "gps_position_only": True}),
        "gps_outages": [[float(a), float(b)] for a, b in gps_outages or []],
        "duration_s": duration,
        "distortion": bool(distortion and not ideal),
        "ideal": bool(ideal),
        "reference": reference,
        "mag_disturbance_intervals_s": [list(iv) for iv in intervals],
        "mag_rate_hz": float(imp.mag_rate_hz or rate_hz),
        "impairments": imp.to_meta(),
        "gps_events": gps_events,
        "imu_gaps_s": [list(g) for g in imu_gaps],
        **vehicle.to_meta(),
    })
    log.add("imu", t[keep_imu], np.hstack((gyro, accel))[keep_imu])
    log.add("mag", t_mag[keep_mag], mag[keep_mag])
    log.add("gps", t_gps, gps)
    log.add("ref", t, ref)
    euler = kin.euler[1:].copy()
    euler[:, 2] = wrap_pi(euler[:, 2])
    truth = Truth(
        t=t, quat=q, euler=euler, pos_ned=kin.pos[1:], vel_ned=kin.vel[1:], acc_ned=kin.acc[1:],
        omega_body=omega, wind_ned=kin.wind[1:], airspeed=kin.airspeed[1:],
        mag_disturbance_body=disturbance, disturbance_intervals=intervals,
    )
    return log, truth


def simulate(
    scenario: str,
    seed: int,
    *,
    vehicle_seed: int | None = None,
    rate_hz: float = 100.0,
    gps_rate_hz: float = 1.0,
    duration_s: float | None = None,
    distortion: bool = True,
    ideal: bool = False,
    reference: str = "truth",
    gps_outages: list[tuple[float, float]] | None = None,
    gps_latency_s: float | None = None,
    impairments: Impairments | str | None = None,
) -> SensorLog:
    """Simulate one deterministic run of a scenario (the paper's car or flight test).

    Args:
        scenario: "car", "flight", "multicopter" or "circles" (a car's calibration drive).
        seed: The trajectory and noise draws.
        vehicle_seed: The vehicle's constants (hard and soft iron, turn-on biases, scale factors,
            misalignment, electrical load); default ``seed``.
        rate_hz: IMU and magnetometer rate, Hz.
        gps_rate_hz: GPS rate, Hz.
        duration_s: The run's length, s (None: the scenario's, car 1200 s, flight 900 s);
            shorter runs keep the rules that fit.
        distortion: The vehicle's magnetic distortion and disturbances on or off.
        ideal: No sensor errors at all (IMU, magnetometer, GPS, vibration, distortion); the
            receiver's and logger's properties among the impairments (position-only fixes,
            latency, gaps, rate) stay.
        reference: The ``ref`` stream: "truth" (exact) or "ins" (a reference INS, about 0.075°
            per axis, slowly varying).
        gps_outages: (start s, length s) intervals without GPS.
        gps_latency_s: Each fix stamped this much after the instant it describes (None: the
            impairments', default 0).
        impairments: An ``Impairments`` or the name of one in
            ``mpo_ahrs.sim.impairments.IMPAIRMENTS`` ("none", "road"): hard iron, field
            anomalies, position-only GPS, GPS glitches and jumps, latency, IMU logging gaps, the
            magnetometer's own rate.

    Returns:
        The log, with ``imu``, ``mag``, ``gps`` and ``ref`` streams, with the vehicle and the run's
        settings in ``meta``.
    """
    return simulate_with_truth(
        scenario, seed, vehicle_seed=vehicle_seed, rate_hz=rate_hz, gps_rate_hz=gps_rate_hz,
        duration_s=duration_s, distortion=distortion, ideal=ideal, reference=reference,
        gps_outages=gps_outages, gps_latency_s=gps_latency_s, impairments=impairments,
    )[0]
