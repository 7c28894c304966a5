"""Truth trajectories of the car and flight scenarios, NED navigation frame.

Both builders return a ``Kinematics``: attitude sampled at the IMU instants, and a continuous-time
velocity (a quintic interpolating spline through smooth velocity samples) whose derivative is the
true acceleration and whose antiderivative is the true position, so position, velocity and
acceleration are exactly consistent at every instant (the GPS samples them between IMU instants).

Every random draw comes from the generator handed in; draws that shape the trajectory are made per
segment or on a fixed 20 Hz base grid, so a seed gives the same trajectory at every IMU rate.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.interpolate import BSpline, CubicSpline, make_interp_spline
from scipy.ndimage import convolve1d
from scipy.signal import butter, sosfiltfilt

from ..rotations import euler_to_quat
from .sensors import DEG, G0

BASE_RATE_HZ = 20.0  #: grid of the random processes that shape the trajectory


@dataclass
class Kinematics:
    """Truth at the n+1 instants ``t`` (the last one only closes the last gyro interval).

    ``euler`` (roll, pitch, yaw) rad with yaw unwrapped; ``quat`` body->NED; ``pos``/``vel``/``acc``
    NED m, m/s, m/s^2 (``pos`` relative to the start); ``wind`` NED m/s (air mass velocity, zero for
    the car); ``speed`` m/s over ground; ``vel_spline``/``pos_spline`` evaluate the continuous-time
    truth at any time within [t[0], t[-1]]; ``airspeed`` m/s (the car: its speed).
    """

    t: np.ndarray
    euler: np.ndarray
    quat: np.ndarray
    pos: np.ndarray
    vel: np.ndarray
    acc: np.ndarray
    wind: np.ndarray
    speed: np.ndarray
    airspeed: np.ndarray
    vel_spline: BSpline
    pos_spline: "_StartRelative"


# ----------------------------------------------------------------------------- shared helpers


def _hann_kernel(width_samples: float) -> np.ndarray:
    m = max(int(round(width_samples)), 1)
    k = np.sin(np.pi * (np.arange(m) + 0.5) / m) ** 2
    return k / k.sum()


def hann_smooth(x: np.ndarray, width_samples: float) -> np.ndarray:
    """Centred moving average with a Hann window (positive, compact: bounds of x and of its slope
    are preserved, constant stretches longer than the window stay exactly constant inside)."""
    return convolve1d(x, _hann_kernel(width_samples), axis=0, mode="nearest")


def _lowpass_noise(rng: np.random.Generator, n: int, cutoff: float, dims: int = 1) -> np.ndarray:
    """Zero-phase band-limited Gaussian noise (n, dims); ``cutoff`` as a fraction of Nyquist.
    Normalised to unit standard deviation per column."""
    sos = butter(2, cutoff, output="sos")
    x = sosfiltfilt(sos, rng.normal(size=(n, dims)), axis=0)
    return x / x.std(axis=0)


def _base_process(rng: np.random.Generator, t: np.ndarray, cutoff_hz: float, dims: int) -> tuple[np.ndarray, np.ndarray]:
    """Band-limited unit-std noise drawn on the fixed base grid and its time derivative, both
    interpolated (C2 cubic) to the instants t: independent of the IMU rate."""
    # At least a minute of base grid, so that the zero-phase filter has room on short runs.
    tb = np.arange(int(np.ceil(max(t[-1], 60.0) * BASE_RATE_HZ)) + 2) / BASE_RATE_HZ
    x = _lowpass_noise(rng, len(tb), cutoff_hz / (0.5 * BASE_RATE_HZ), dims)
    spline = CubicSpline(tb, x, axis=0)
    return spline(t), spline(t, 1)


def _smootherstep(x: np.ndarray) -> np.ndarray:
    x = np.clip(x, 0.0, 1.0)
    return x**3 * (x * (6.0 * x - 15.0) + 10.0)


def _finish(t: np.ndarray, euler: np.ndarray, vel_spline: BSpline, wind: np.ndarray,
            airspeed: np.ndarray) -> Kinematics:
    """Sample the continuous-time truth defined by ``vel_spline`` at the instants t."""
    pos_spline = _StartRelative(vel_spline.antiderivative(), t[0])
    vel = vel_spline(t)
    return Kinematics(
        t=t, euler=euler, quat=euler_to_quat(euler[:, 0], euler[:, 1], euler[:, 2]),
        pos=pos_spline(t), vel=vel, acc=vel_spline.derivative()(t), wind=wind,
        speed=np.linalg.norm(vel[:, :2], axis=1), airspeed=airspeed, vel_spline=vel_spline,
        pos_spline=pos_spline,
    )


class _StartRelative:
    """The antiderivative of the velocity, shifted to be zero at the start time."""

    def __init__(self, antiderivative: BSpline, t0: float) -> None:
        self.antiderivative = antiderivative
        self.offset = antiderivative(t0)

    def __call__(self, x: np.ndarray) -> np.ndarray:
        return self.antiderivative(x) - self.offset


def _cumtrapz(y: np.ndarray, dx: float) -> np.ndarray:
    return np.concatenate(([0.0], np.cumsum(0.5 * (y[1:] + y[:-1])) * dx))


def _piecewise(t: np.ndarray, starts: np.ndarray, values: np.ndarray) -> np.ndarray:
    """Piecewise-constant signal: values[i] from starts[i] on (starts ascending, starts[0] <= t[0])."""
    return values[np.clip(np.searchsorted(starts, t, side="right") - 1, 0, len(values) - 1)]


# ----------------------------------------------------------------------------- car

CAR_REST_START_S = 30.0  #: initial alignment at rest
CAR_STOP_S = 20.0  #: each later stop
CAR_STOP_FRACTIONS = (0.4, 0.75)  #: stops planned at these fractions of the run
CAR_DS = 0.5  #: road grid, m
CAR_A_LAT_PLAN = 4.5  #: m/s^2; rule 6, the margin absorbs the speed smoothing
CAR_A_LONG_PLAN = 2.2  #: m/s^2; rule 3
CAR_V_CRUISE = (20.0, 30.0)  #: m/s, per straight
CAR_STRAIGHT_M = (100.0, 800.0)
CAR_CURVE_RADIUS_M = (30.0, 400.0)
CAR_HAIRPIN_RADIUS_M = (15.0, 30.0)
CAR_HAIRPIN_DEG = (150.0, 200.0)
CAR_CURVE_DEG = (40.0, 160.0)
CAR_HAIRPIN_PROB = 0.35
CAR_GRADE_MAX = (0.06, 0.08)
CAR_GRADE_WAVELENGTH_M = 4000.0
CAR_BANK_MAX = 3.0 * DEG
CAR_BANK_CURVATURE_M = 60.0  #: bank = 3 deg * tanh(60 m * curvature)
CAR_ROLL_PER_ALAT = -0.4 * DEG  #: rad per m/s^2: the body rolls out of the turn
CAR_PITCH_PER_ALONG = 0.3 * DEG  #: rad per m/s^2: squats (nose up) when accelerating
CAR_KAPPA_SMOOTH_M = 10.0
CAR_SPEED_SMOOTH_S = 1.0
CAR_MIN_TURNS = 10.0
CAR_MIN_TURNS_EACH_WAY = 3.0


def _log_uniform(rng: np.random.Generator, lo: float, hi: float) -> float:
    return float(np.exp(rng.uniform(np.log(lo), np.log(hi))))


@dataclass
class _Road:
    """The road on a grid of path length s (m): curvature (1/m, positive turning right), heading,
    grade, bank (rad) and the cruise speed wanted on each stretch (m/s)."""

    s: np.ndarray
    kappa: np.ndarray
    heading: np.ndarray
    grade: np.ndarray
    bank: np.ndarray
    v_cruise: np.ndarray


def _car_road(rng: np.random.Generator, length_m: float) -> _Road:
    kappas, cruises, total = [], [], 0.0
    while total < length_m:
        v = rng.uniform(*CAR_V_CRUISE)
        n = int(round(_log_uniform(rng, *CAR_STRAIGHT_M) / CAR_DS))
        if rng.random() < CAR_HAIRPIN_PROB:
            radius, angle = rng.uniform(*CAR_HAIRPIN_RADIUS_M), rng.uniform(*CAR_HAIRPIN_DEG) * DEG
        else:
            radius, angle = _log_uniform(rng, *CAR_CURVE_RADIUS_M), rng.uniform(*CAR_CURVE_DEG) * DEG
        k0 = rng.choice([-1.0, 1.0]) / radius
        arc = radius * angle
        # Clothoid entry and exit; the heading change k0 * (plateau + one ramp) equals the angle.
        n_ramp = max(int(round(np.clip(0.25 * arc, 5.0, 40.0) / CAR_DS)), 1)
        n_arc = max(int(round(arc / CAR_DS)) - n_ramp, 0)
        ramp = (np.arange(n_ramp) + 0.5) / n_ramp * k0
        turn = np.concatenate((ramp, np.full(n_arc, k0), ramp[::-1]))
        kappas += [np.zeros(n), turn]
        cruises += [np.full(n + len(turn), v)]
        total += (n + len(turn)) * CAR_DS
    kappa = hann_smooth(np.concatenate(kappas), CAR_KAPPA_SMOOTH_M / CAR_DS)
    s = np.arange(len(kappa)) * CAR_DS
    heading = rng.uniform(0.0, 2.0 * np.pi) + _cumtrapz(kappa, CAR_DS)
    x = _lowpass_noise(rng, len(s), 2.0 * CAR_DS / CAR_GRADE_WAVELENGTH_M)[:, 0]
    grade = rng.uniform(*CAR_GRADE_MAX) * x / np.abs(x).max()
    bank = CAR_BANK_MAX * np.tanh(CAR_BANK_CURVATURE_M * kappa)
    return _Road(s, kappa, heading, grade, bank, np.concatenate(cruises))


def _speed_limits(road: _Road, stops: np.ndarray) -> np.ndarray:
    """Fastest speed (m/s) on the road grid within the lateral and longitudinal limits, zero at
    the start and at the stop indices: forward (acceleration) and backward (braking) passes of
    v[i+1]^2 <= v[i]^2 + 2 a ds, each one vectorised as a running minimum."""
    with np.errstate(divide="ignore"):
        w = np.minimum(road.v_cruise, np.sqrt(CAR_A_LAT_PLAN / np.abs(road.kappa))) ** 2
    w[0] = 0.0
    w[stops] = 0.0
    ramp = 2.0 * CAR_A_LONG_PLAN * CAR_DS * np.arange(len(w))
    w = np.minimum.accumulate(w - ramp) + ramp
    w = (np.minimum.accumulate(w[::-1] - ramp) + ramp)[::-1]
    return np.sqrt(np.maximum(w, 0.0))


def _travel_time(v: np.ndarray) -> np.ndarray:
    """Time (s) to reach each road grid point at speeds v (constant acceleration per cell)."""
    with np.errstate(divide="ignore"):
        return np.concatenate(([0.0], np.cumsum(2.0 * CAR_DS / (v[1:] + v[:-1]))))


def _turns(heading: np.ndarray) -> tuple[float, float]:
    """Total right and left heading change, in full turns."""
    d = np.diff(heading)
    return d[d > 0].sum() / (2 * np.pi), -d[d < 0].sum() / (2 * np.pi)


def car_kinematics(rng: np.random.Generator, t: np.ndarray, duration_s: float,
                   rules_duration_s: float) -> Kinematics:
    """The car run: 30 s at rest, then the road at the planned speeds, with up to two 20 s stops.

    The road is redrawn (deterministically, from the same generator) until the first
    ``rules_duration_s`` of driving turn through at least 10 full turns, 3 each way.
    """
    rest = min(CAR_REST_START_S, duration_s)
    horizon = max(duration_s, rules_duration_s)
    while True:
        road = _car_road(rng, CAR_V_CRUISE[1] * horizon + 1000.0)
        t_free = _travel_time(_speed_limits(road, np.array([], dtype=int)))
        driven = np.searchsorted(t_free, rules_duration_s - CAR_REST_START_S
                                 - len(CAR_STOP_FRACTIONS) * (CAR_STOP_S + 15.0))
        right, left = _turns(road.heading[:driven])
        if right + left >= CAR_MIN_TURNS and min(right, left) >= CAR_MIN_TURNS_EACH_WAY:
            break
    # Stops where they fit, on the straight nearest to the planned time.
    straight = np.flatnonzero(road.kappa == 0.0)
    stops: list[int] = []
    for k, fraction in enumerate(CAR_STOP_FRACTIONS):
        t_stop = fraction * duration_s
        if t_stop - rest < 60.0 or duration_s - t_stop < 50.0:
            continue
        i = np.searchsorted(t_free, t_stop - rest - k * CAR_STOP_S)
        stops.append(int(straight[np.argmin(np.abs(straight - i))]))
    stop_idx = np.array(sorted(set(stops)), dtype=int)
    v_plan = _speed_limits(road, stop_idx)
    t_knot = _travel_time(v_plan) + rest + CAR_STOP_S * np.searchsorted(stop_idx, np.arange(len(v_plan)))
    # Each stop: an arrival and a departure knot, both at zero speed.
    t_knot = np.insert(t_knot, stop_idx + 1, t_knot[stop_idx] + CAR_STOP_S)
    v_knot = np.insert(v_plan, stop_idx + 1, 0.0)
    if rest > 0.0:
        t_knot, v_knot = np.concatenate(([0.0], t_knot)), np.concatenate(([0.0], v_knot))
    dt = t[1] - t[0]
    # Smoothing delayed by half its window, so that motion starts when planned (t = 30 s).
    v = hann_smooth(np.interp(t - 0.5 * CAR_SPEED_SMOOTH_S, t_knot, v_knot), CAR_SPEED_SMOOTH_S / dt)
    s = _cumtrapz(v, dt)
    along = CubicSpline(road.s, np.column_stack((road.heading, road.grade, road.bank, road.kappa)))(s)
    heading, grade, bank, kappa = along.T
    a_long, a_lat = np.gradient(v, dt), v * v * kappa
    euler = np.column_stack((
        bank + CAR_ROLL_PER_ALAT * a_lat,
        np.arctan(grade) + CAR_PITCH_PER_ALONG * a_long,
        heading,
    ))
    gamma = np.arctan(grade)
    vel = v[:, None] * np.column_stack((np.cos(gamma) * np.cos(heading),
                                        np.cos(gamma) * np.sin(heading), -np.sin(gamma)))
    return _finish(t, euler, make_interp_spline(t, vel, k=5), np.zeros_like(vel), v)


# ----------------------------------------------------------------------------- circles

CIRCLES_REST_S = 10.0  #: at rest before driving off
CIRCLES_SPEED = (3.0, 5.0)  #: m/s: a slow calibration drive, below the usual course threshold
CIRCLES_TURNS = 4.0  #: full circles driven in the run
CIRCLES_RAMP_S = 4.0  #: speed ramps up (and down at the end) over this time


def circles_kinematics(rng: np.random.Generator, t: np.ndarray, duration_s: float) -> Kinematics:
    """A calibration drive: at rest, then ``CIRCLES_TURNS`` full circles at a steady low speed in
    one direction (drawn), slowing to a stop at the end; level ground, the body rolling out of the
    turn and pitching with the longitudinal acceleration as the car does."""
    rest = min(CIRCLES_REST_S, 0.25 * duration_s)
    speed = rng.uniform(*CIRCLES_SPEED)
    sign = rng.choice([-1.0, 1.0])
    dt = t[1] - t[0]
    ramp = min(CIRCLES_RAMP_S, 0.2 * (duration_s - rest))
    v = speed * (_smootherstep((t - rest) / ramp) - _smootherstep((t - (duration_s - ramp)) / ramp))
    s = _cumtrapz(v, dt)
    radius = s[-1] / (2.0 * np.pi * CIRCLES_TURNS)
    heading = rng.uniform(0.0, 2.0 * np.pi) + sign * s / radius
    a_long, a_lat = np.gradient(v, dt), sign * v * v / radius
    euler = np.column_stack((CAR_ROLL_PER_ALAT * a_lat, CAR_PITCH_PER_ALONG * a_long, heading))
    vel = v[:, None] * np.column_stack((np.cos(heading), np.sin(heading), np.zeros_like(v)))
    return _finish(t, euler, make_interp_spline(t, vel, k=5), np.zeros_like(vel), v)


# ----------------------------------------------------------------------------- flight

FLIGHT_REST_S = 30.0
FLIGHT_ROLL_ACCEL = (2.0, 2.8)  #: m/s^2 on the runway
FLIGHT_ROTATE_SPEED = (26.0, 29.0)  #: m/s
FLIGHT_CLIMB_SPEED = (36.0, 40.0)
FLIGHT_CLIMB_GAMMA_DEG = (4.0, 6.0)
FLIGHT_CLIMB_OUT_S = (60.0, 90.0)
FLIGHT_AIR_ACCEL = 1.0  #: m/s^2 airspeed changes in the air
FLIGHT_CRUISE = (40.0, 52.0)  #: m/s (rule 35-55: the margin keeps the crab angle near 15 deg)
FLIGHT_STRAIGHT_S = (15.0, 40.0)  #: long enough for roll-out, then a climb/descent change
FLIGHT_TURN_HOLD_S = (10.0, 60.0)
FLIGHT_BANK_DEG = (18.0, 34.0)  #: rule 15-40: margin for turbulence and manoeuvre load
FLIGHT_CLIMB_DEG = (3.0, 6.0)
FLIGHT_DESCENT_DEG = (3.0, 10.0)
FLIGHT_ALT_BAND_M = (300.0, 800.0)  #: climb below, descend above (above ground)
FLIGHT_FINAL_DESCENT_S = 90.0
FLIGHT_FINAL_SPEED = 40.0
FLIGHT_ALPHA_DEG, FLIGHT_ALPHA_SPEED = 3.5, 35.0  #: angle of attack 3.5 deg at 35 m/s, ~ 1/V^2
W_SPEED_S, W_BANK_S, W_GAMMA_S, W_AIR_S = 2.0, 4.0, 8.0, 3.0  #: transition times
TURB_RATE_DEG_S = (3.0, 2.0)  #: roll, pitch rate std of the turbulence
TURB_BANDWIDTH_HZ = 1.0
WIND_SPEED = (5.0, 10.0)
GUST_SIGMA, GUST_BANDWIDTH_HZ = 0.8, 0.15
WIND_FULL_AGL_M = 100.0  #: the wind grows from zero on the runway to full at this height


@dataclass
class _FlightPlan:
    starts: np.ndarray  #: s
    airspeed: np.ndarray  #: m/s
    bank: np.ndarray  #: rad, commanded
    gamma: np.ndarray  #: rad, flight-path angle
    gamma_starts: np.ndarray  #: s, when each flight-path angle is commanded
    t_rotate: float
    roll_accel: float


def _flight_plan(rng: np.random.Generator, duration_s: float) -> _FlightPlan:
    rest = min(FLIGHT_REST_S, duration_s)
    roll_accel = rng.uniform(*FLIGHT_ROLL_ACCEL)
    t_rot = rest + rng.uniform(*FLIGHT_ROTATE_SPEED) / roll_accel
    v_climb, g_climb = rng.uniform(*FLIGHT_CLIMB_SPEED), rng.uniform(*FLIGHT_CLIMB_GAMMA_DEG) * DEG
    t_cur = t_rot + rng.uniform(*FLIGHT_CLIMB_OUT_S)
    segs = [(0.0, 0.0, 0.0, 0.0), (rest, v_climb, 0.0, 0.0), (t_rot, v_climb, 0.0, g_climb)]
    gamma_starts = [0.0, rest, t_rot]
    height = v_climb * np.sin(g_climb) * (t_cur - t_rot)
    t_final = duration_s - FLIGHT_FINAL_DESCENT_S if duration_s >= 4 * FLIGHT_FINAL_DESCENT_S else duration_s
    signs: list[float] = []
    turn_next = False
    while t_cur < t_final:
        v = rng.uniform(*FLIGHT_CRUISE)
        if turn_next:
            dur = rng.uniform(*FLIGHT_TURN_HOLD_S) + W_BANK_S
            # The first two turns go opposite ways, so every run turns both ways.
            sign = -signs[0] if len(signs) == 1 else rng.choice([-1.0, 1.0])
            bank = sign * rng.uniform(*FLIGHT_BANK_DEG) * DEG
            if t_cur + dur > t_final:  # a turn that cannot be held fully is flown straight
                bank = 0.0
            else:
                signs.append(sign)
        else:
            dur, bank = rng.uniform(*FLIGHT_STRAIGHT_S), 0.0
        if bank != 0.0:
            # Turns keep the flight-path angle: a push-over or pull-up while banked would load
            # the turn (bank = atan(V turn rate / (g - vertical acceleration))) beyond 40 deg.
            gamma = segs[-1][3]
        elif height < FLIGHT_ALT_BAND_M[0]:
            gamma = rng.uniform(*FLIGHT_CLIMB_DEG) * DEG
        elif height > FLIGHT_ALT_BAND_M[1]:
            gamma = -rng.uniform(*FLIGHT_DESCENT_DEG) * DEG
        else:
            gamma = rng.choice([0.0, 1.0, -1.0], p=[0.5, 0.25, 0.25]) * rng.uniform(3.0, 6.0) * DEG
        dur = min(dur, t_final - t_cur)
        # After a turn, the flight-path angle changes once the wings are level.
        gamma_starts.append(t_cur + (W_BANK_S if segs[-1][2] != 0.0 else 0.0))
        segs.append((t_cur, v, bank, gamma))
        height += v * np.sin(gamma) * dur
        t_cur += dur
        turn_next = not turn_next
    if t_final < duration_s:
        drop = max(height - 100.0, 0.0)
        gamma = -min(5.0 * DEG, np.arcsin(min(drop / (FLIGHT_FINAL_SPEED * FLIGHT_FINAL_DESCENT_S), 1.0)))
        gamma_starts.append(t_final + (W_BANK_S if segs[-1][2] != 0.0 else 0.0))
        segs.append((t_final, FLIGHT_FINAL_SPEED, 0.0, gamma))
    starts, airspeed, bank, gamma = (np.array(c) for c in zip(*segs))
    # A straight cut short at the end may start its successor before its delayed gamma change.
    gamma_starts = np.maximum.accumulate(gamma_starts)
    return _FlightPlan(starts, airspeed, bank, gamma, gamma_starts, t_rot, roll_accel)


def _rate_limited(t: np.ndarray, target: np.ndarray, limit: np.ndarray) -> np.ndarray:
    """First-order rate limiter on the (coarse) grid t: a cheap loop of D * 10 steps."""
    out = np.empty_like(target)
    x = target[0]
    for i in range(len(t)):
        if i:
            step = limit[i] * (t[i] - t[i - 1])
            x += min(max(target[i] - x, -step), step)
        out[i] = x
    return out


def flight_kinematics(rng: np.random.Generator, t: np.ndarray, duration_s: float) -> Kinematics:
    """The flight: 30 s at rest, take-off roll, climb-out, a circuit of coordinated turns with
    climbs and descents, final descent; wind with gusts above the runway, light turbulence."""
    plan = _flight_plan(rng, duration_s)
    dt = t[1] - t[0]
    # Airspeed: rate limited (runway acceleration, then gentle changes in the air), smoothed.
    tc = np.arange(int(np.ceil(t[-1] * 10.0)) + 1) / 10.0
    limit = np.where(tc < plan.t_rotate, plan.roll_accel, FLIGHT_AIR_ACCEL)
    v_coarse = _rate_limited(tc, _piecewise(tc, plan.starts, plan.airspeed), limit)
    airspeed = hann_smooth(np.interp(t - 0.5 * W_SPEED_S, tc, v_coarse), W_SPEED_S / dt)
    # Commands take effect from their start over one transition time (window delayed by half).
    bank_cmd = hann_smooth(_piecewise(t, plan.starts + 0.5 * W_BANK_S, plan.bank), W_BANK_S / dt)
    gamma = hann_smooth(_piecewise(t, plan.gamma_starts + 0.5 * W_GAMMA_S, plan.gamma), W_GAMMA_S / dt)
    airborne = hann_smooth((t >= plan.t_rotate + 0.5 * W_AIR_S).astype(float), W_AIR_S / dt)
    # Coordinated turn rate of the commanded bank; heading is the air-relative heading.
    turn_rate = G0 * np.tan(bank_cmd) / np.maximum(airspeed, 1.0)
    heading = rng.uniform(0.0, 2.0 * np.pi) + _cumtrapz(turn_rate, dt)
    v_air = airspeed[:, None] * np.column_stack((np.cos(gamma) * np.cos(heading),
                                                 np.cos(gamma) * np.sin(heading), -np.sin(gamma)))
    height = _cumtrapz(airspeed * np.sin(gamma), dt)
    wind_speed, wind_from = rng.uniform(*WIND_SPEED), rng.uniform(0.0, 2.0 * np.pi)
    gust = GUST_SIGMA * _base_process(rng, t, GUST_BANDWIDTH_HZ, 2)[0]
    wind = np.zeros_like(v_air)
    wind[:, :2] = _smootherstep(height / WIND_FULL_AGL_M)[:, None] * (
        -wind_speed * np.array([np.cos(wind_from), np.sin(wind_from)]) + gust)
    # One spline of air velocity and wind: their sum is the ground velocity (same knots).
    both = make_interp_spline(t, np.hstack((v_air, wind)), k=5)
    a_air = both.derivative()(t)[:, :3]
    ground = BSpline(both.t, both.c[:, :3] + both.c[:, 3:], both.k)
    alpha = airborne * FLIGHT_ALPHA_DEG * DEG * (FLIGHT_ALPHA_SPEED / np.maximum(airspeed, 25.0)) ** 2
    pitch = gamma + alpha
    # Coordinated: roll so that the body y axis is normal to the air-relative specific force.
    f = a_air - np.array([0.0, 0.0, G0])
    ch, sh = np.cos(heading), np.sin(heading)
    fx, fy = ch * f[:, 0] + sh * f[:, 1], -sh * f[:, 0] + ch * f[:, 1]
    fz = np.sin(pitch) * fx + np.cos(pitch) * f[:, 2]
    roll = np.arctan2(fy, -fz)
    x, xdot = _base_process(rng, t, TURB_BANDWIDTH_HZ, 2)
    turbulence = airborne[:, None] * x * (np.array(TURB_RATE_DEG_S) * DEG / xdot.std(axis=0))
    euler = np.column_stack((roll + turbulence[:, 0], pitch + turbulence[:, 1], heading))
    return _finish(t, euler, ground, wind, airspeed)


# ----------------------------------------------------------------------------- multicopter

COPTER_REST_S = 20.0  #: on the ground before take-off
COPTER_CLIMB_SPEED = 2.0  #: m/s, vertical take-off and landing
COPTER_HEIGHT_M = (10.0, 30.0)
COPTER_HOVER_S = (8.0, 20.0)
COPTER_YAW_TURN_DEG = (90.0, 270.0)  #: turned on the spot while hovering, either way
COPTER_YAW_RATE_DEG_S = (20.0, 45.0)
COPTER_TRANSLATE_S = (10.0, 30.0)
COPTER_SPEED = (2.0, 8.0)  #: m/s, in a direction drawn apart from the heading (sideways, backwards)
COPTER_TRANSLATE_YAW_RATE_DEG_S = 10.0  #: at most, turning slowly while translating
COPTER_SMOOTH_S = 5.0  #: velocity and yaw-rate transitions
COPTER_DRAG = 0.3  #: 1/s, rotor drag per unit of air-relative velocity: tilts it into the motion
COPTER_WOBBLE_DEG = 0.5  #: roll/pitch std of the attitude controller's small corrections
COPTER_WOBBLE_HZ = 1.5
COPTER_LAND_S = 20.0  #: from the start of the descent to the end


def multicopter_kinematics(rng: np.random.Generator, t: np.ndarray, duration_s: float) -> Kinematics:
    """A multicopter flight: at rest, vertical take-off, then hovers in which it turns on the spot
    and slow translations in directions drawn apart from its heading (so the GPS course is no
    heading), landing at the end. The tilt is the one the thrust needs: the body z axis against the
    specific force plus the rotor drag of the velocity, which the accelerometer sees."""
    dt = t[1] - t[0]
    height = rng.uniform(*COPTER_HEIGHT_M)
    climb_s = height / COPTER_CLIMB_SPEED
    t_air = min(COPTER_REST_S, 0.2 * duration_s)
    t_land = max(duration_s - COPTER_LAND_S, t_air + climb_s)
    # Segments after the climb: alternately hover (turning on the spot) and translate.
    starts, vel_cmd, rate_cmd = [0.0, t_air], [np.zeros(3), np.array([0.0, 0.0, -COPTER_CLIMB_SPEED])], [0.0, 0.0]
    s, hover = t_air + climb_s, True
    while s < t_land:
        if hover:
            turn = rng.uniform(*COPTER_YAW_TURN_DEG) * DEG * rng.choice([-1.0, 1.0])
            rate = rng.uniform(*COPTER_YAW_RATE_DEG_S) * DEG * np.sign(turn)
            length = max(rng.uniform(*COPTER_HOVER_S), abs(turn / rate) + COPTER_SMOOTH_S)
            starts += [s, s + abs(turn / rate)]
            vel_cmd += [np.zeros(3), np.zeros(3)]
            rate_cmd += [rate, 0.0]
        else:
            length = rng.uniform(*COPTER_TRANSLATE_S)
            direction = rng.uniform(0.0, 2.0 * np.pi)
            speed = rng.uniform(*COPTER_SPEED)
            starts.append(s)
            vel_cmd.append(speed * np.array([np.cos(direction), np.sin(direction), 0.0]))
            rate_cmd.append(rng.uniform(-1.0, 1.0) * COPTER_TRANSLATE_YAW_RATE_DEG_S * DEG)
        s, hover = s + length, not hover
    starts += [t_land, t_land + climb_s]
    vel_cmd += [np.array([0.0, 0.0, COPTER_CLIMB_SPEED]), np.zeros(3)]
    rate_cmd += [0.0, 0.0]
    starts_a = np.array(starts)
    vel = hann_smooth(_piecewise(t, starts_a + 0.5 * COPTER_SMOOTH_S, np.array(vel_cmd)), COPTER_SMOOTH_S / dt)
    yaw_rate = hann_smooth(_piecewise(t, starts_a + 0.5 * COPTER_SMOOTH_S, np.array(rate_cmd)), COPTER_SMOOTH_S / dt)
    spline = make_interp_spline(t, vel, k=5)
    acc = spline.derivative()(t)
    yaw = rng.uniform(0.0, 2.0 * np.pi) + _cumtrapz(yaw_rate, dt)
    # Thrust per unit mass: the acceleration less gravity, plus what overcomes the drag; it acts
    # along the body's up axis.
    thrust = acc - np.array([0.0, 0.0, G0]) + COPTER_DRAG * spline(t)
    z_b = -thrust / np.linalg.norm(thrust, axis=1, keepdims=True)
    cy, sy = np.cos(yaw), np.sin(yaw)
    wx, wy, wz = cy * z_b[:, 0] + sy * z_b[:, 1], -sy * z_b[:, 0] + cy * z_b[:, 1], z_b[:, 2]
    airborne = hann_smooth(((t > t_air) & (t < t_land + climb_s)).astype(float), COPTER_SMOOTH_S / dt)
    x, _ = _base_process(rng, t, COPTER_WOBBLE_HZ, 2)
    wobble = airborne[:, None] * x * COPTER_WOBBLE_DEG * DEG
    roll = np.arctan2(-wy, np.hypot(wx, wz)) + wobble[:, 0]
    pitch = np.arctan2(wx, wz) + wobble[:, 1]
    speed = np.linalg.norm(vel[:, :2], axis=1)
    return _finish(t, np.column_stack((roll, pitch, yaw)), spline, np.zeros_like(vel), speed)
