"""Adversarial input to the four estimators through their public API: invalid settings, and
(further below) degenerate samples and timing. Every failure must be a clear error naming the
setting or sample; every output a finite, honest estimate."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest

from mpo_ahrs import _core
from mpo_ahrs.estimate import ESTIMATORS, make_estimator
from mpo_ahrs.log import LogError

NAMES = list(ESTIMATORS)


#: Values of the wrong type for a setting (the right type is a float, bool, int or string).
WRONG_TYPES = [("tilt_noise", "abc"), ("tilt_noise", None), ("tilt_noise", [1.0, 2.0]), ("gyro_bias", "yes"),
               ("use_mag", 0), ("body_velocity", 3), ("gate_timeout", "x"), ("terms", -1),
               ("terms", 1.5)]


@pytest.mark.parametrize("name, key, value", [(n, k, v) for n in NAMES for k, v in WRONG_TYPES
                                              if k in ESTIMATORS[n].setting_names()])
def test_wrongly_typed_setting_is_a_value_error_naming_it(name: str, key: str, value: object) -> None:
    with pytest.raises(ValueError, match=key) as info:
        ESTIMATORS[name](**{key: value})
    assert repr(value) in str(info.value)
    with pytest.raises(LogError, match=key):
        make_estimator(name, {}, {key: value})


@pytest.mark.parametrize("name", NAMES)
def test_invalid_values_name_the_setting(name: str) -> None:
    cls = ESTIMATORS[name]
    with pytest.raises(ValueError, match="heading_correction"):
        cls(heading_correction=[0.0, float("nan"), 0.0, 0.0, 0.0])
    with pytest.raises(ValueError, match="gps_min_speed"):
        cls(gps_min_speed=float("inf"))
    # Degrees where radians are expected: 10 "rad" of declination is no angle east of north.
    with pytest.raises(ValueError, match="declination"):
        cls(declination=10.0)
    assert cls(declination=-3.0).settings()["declination"] == -3.0
    if "gain_param" in cls.setting_names():
        with pytest.raises(ValueError, match="gain_param"):
            cls(gain_policy="on-change", gain_param=-1.0)
        with pytest.raises(ValueError, match="gain_param"):
            cls(gain_policy="periodic", gain_param=float("nan"))


def test_cli_reports_a_wrongly_typed_setting(tmp_path) -> None:
    """``--set tilt_noise=abc`` used to end in a TypeError traceback."""
    from mpo_ahrs.io import write_log
    from mpo_ahrs.sim import simulate

    log_path = tmp_path / "run.h5"
    write_log(simulate("car", 0, duration_s=5.0), log_path)
    r = subprocess.run([sys.executable, "-m", "mpo_ahrs.cli", "estimate", str(log_path), "-q", "--set", "tilt_noise=abc",
                        "-o", str(tmp_path / "est.h5")], capture_output=True, text=True)
    assert r.returncode == 2, r.stderr
    assert "tilt_noise" in r.stderr and "'abc'" in r.stderr and "Traceback" not in r.stderr


# ---------------------------------------------------------------------------------------------
# Samples and timing.

G = 9.80665
FIELD_NED = np.array([20.0, 0.0, 40.0])  # uT, declination 0


def rotating_body(n: int = 3000, dt: float = 0.01, seed: int = 0, omega=None, field_ned=FIELD_NED):
    """A body at a fixed place turning at ``omega(t)`` (rad/s, body), integrated exactly with
    scipy: timestamps (s), IMU rows (gyro + specific force, noisy, with a gyro bias), magnetometer
    rows (uT, noisy), the true body-to-NED quaternions (scalar first), and a static GPS fix per
    second (t_gps, rows)."""
    from scipy.spatial.transform import Rotation

    omega = omega or (lambda t: np.array([0.1 * np.sin(t), 0.2 * np.cos(0.5 * t), 0.3]))
    t = 1.0 + dt * np.arange(n)
    w = np.array([omega(x) for x in t])
    steps = Rotation.from_rotvec(w[1:] * dt)
    rots = [Rotation.identity()]
    for s in steps:
        rots.append(rots[-1] * s)
    r = Rotation.concatenate(rots)
    rng = np.random.default_rng(seed)
    f_b = r.inv().apply([0.0, 0.0, -G]) + rng.normal(0, 0.05, (n, 3))
    m_b = r.inv().apply(field_ned) + rng.normal(0, 0.3, (n, 3))
    imu = np.ascontiguousarray(np.hstack([w + rng.normal(0, 0.005, (n, 3)) + [0.01, -0.005, 0.008], f_b]))
    q = r.as_quat()[:, [3, 0, 1, 2]]
    every = int(round(1.0 / dt))
    t_gps = np.ascontiguousarray(t[::every])
    gps = np.ascontiguousarray(np.tile([45.0, 7.0, 100.0, 0.0, 0.0, 0.0], (len(t_gps), 1)))
    return t, imu, np.ascontiguousarray(m_b), q, t_gps, gps


def angle_deg(q_est: np.ndarray, q_ref: np.ndarray) -> np.ndarray:
    """Angle of the rotation between two attitudes (deg), from the quaternion inner product."""
    return np.degrees(2.0 * np.arccos(np.clip(np.abs(np.sum(q_est * q_ref, axis=1)), 0.0, 1.0)))


def all_finite(out: dict) -> bool:
    return all(np.all(np.isfinite(out[k])) for k in ("quat", "euler", "gyro_bias", "sigma"))


@pytest.mark.parametrize("name", NAMES)
@pytest.mark.parametrize("jump", [10.0, 1000.0])
def test_clock_jump_restarts_instead_of_integrating_one_gyro_sample_over_it(name: str, jump: float) -> None:
    """Every stream's clock jumps forward while the body is turning: the one gyro reading after
    the jump used to be integrated over the whole interval, a 150-175 deg error that the filters
    never recovered from, reported with a sigma of about 1 deg."""
    t, imu, mag, q, t_gps, gps = rotating_body()
    k = 1500
    t2, tg2 = t.copy(), t_gps.copy()
    t2[k:] += jump
    tg2[t_gps >= t[k]] += jump
    out = ESTIMATORS[name]().process(t2, imu, t2, mag, tg2, gps)
    assert all_finite(out)
    gap = _core.FLAGS["IMU_GAP"]
    assert np.flatnonzero(out["flags"] & gap).tolist() == [k]
    err = angle_deg(out["quat"], q)
    # Restarted from the levelled tilt and the magnetic heading: as good as at the start.
    assert np.max(err[k:]) < 5.0 and np.max(err[k + 300:]) < 3.0 * max(1.0, np.max(err[1000:k]))
    # A gap below the bound is integrated as before.
    t3 = t.copy()
    t3[k:] += 0.5
    out3 = ESTIMATORS[name]().process(t3, imu, t3, mag)
    assert not np.any(out3["flags"] & gap)
    with pytest.raises(ValueError, match="max_imu_gap"):
        ESTIMATORS[name](max_imu_gap=0.0)


@pytest.mark.parametrize("name", NAMES)
def test_imu_outage_in_flight(name: str) -> None:
    """Ten seconds of every stream lost in a simulated flight: 20 s after the outage the
    estimate is back within 2 deg of the reference (integrating the last gyro reading over the
    outage left the EKF 15-26 deg off for the rest of the run)."""
    from mpo_ahrs.estimate import estimate
    from mpo_ahrs.log import SensorLog
    from mpo_ahrs.sim import simulate

    log = simulate("flight", 3, duration_s=160.0, distortion=False)
    cut = SensorLog(dict(log.streams), dict(log.meta))
    for kind in ("imu", "mag", "gps"):
        s = log[kind]
        keep = (s.t < 80.0) | (s.t > 90.0)
        cut.add(kind, s.t[keep], s.data[keep])
    _, res = estimate(cut, name)
    ref = log["ref"]
    q_ref = ref.data[np.searchsorted(ref.t, res.t)]
    assert np.allclose(ref.t[np.searchsorted(ref.t, res.t)], res.t)
    err = angle_deg(res.quat, q_ref)
    assert np.count_nonzero(res.flags & _core.FLAGS["IMU_GAP"]) == 1
    assert np.max(err[res.t > 110.0]) < 2.0, np.max(err[res.t > 110.0])


@pytest.mark.parametrize("name", NAMES)
def test_start_in_free_fall_waits_for_a_levellable_sample(name: str) -> None:
    """The accelerometer reads zero (free fall) for the first 2 s: roll from a zero reading is
    180 deg, and the filters started upside down and stayed there (errors of 14-180 deg 18 s
    later). They now wait, flagged NOT_INITIALISED, for a sample within accel_reject of g."""
    t, imu, mag, q, t_gps, gps = rotating_body()
    imu[:200, 3:] = 0.0
    out = ESTIMATORS[name]().process(t, imu, t, mag, t_gps, gps)
    assert all_finite(out)
    waiting = (out["flags"] & _core.FLAGS["NOT_INITIALISED"]) != 0
    assert waiting[:200].all() and not waiting[200:].any()
    err = angle_deg(out["quat"], q)
    assert np.max(err[200:]) < 8.0, np.max(err[200:])
    # Free fall in the middle of a run is bridged by the gyro, the accelerometer rejected (the
    # error-state filters reject on the norm of the low-passed specific force: once it has
    # dropped far enough).
    t, imu, mag, q, t_gps, gps = rotating_body()
    imu[1000:1200, 3:] = 0.0
    out = ESTIMATORS[name]().process(t, imu, t, mag, t_gps, gps)
    rejected = (out["flags"] & _core.FLAGS["ACCEL_REJECTED"]) != 0
    assert rejected[1100:1200].all() and not (out["flags"] & _core.FLAGS["NOT_INITIALISED"]).any()
    assert np.max(angle_deg(out["quat"], q)[1000:]) < 8.0


@pytest.mark.parametrize("name, field", [(n, "zero") for n in NAMES] + [("ekf", "along gravity")])
def test_magnetometer_without_a_horizontal_part_is_not_used(name: str, field: str) -> None:
    """A magnetometer reading all zeros (a dead sensor), or a field along gravity (no
    horizontal part, the heading undefined) carries no heading: the Euler filters took
    ``atan2(0, 0)`` = north as a measurement (149 deg error while the body turned). Such
    samples (horizontal part below 2 % of the field at the estimated tilt) are left out, flagged
    MAG_DISTURBED. A field along gravity is caught only while the tilt estimate is within about
    1 deg (here the EKF's); a larger tilt error gives it a horizontal part of its own."""
    from scipy.spatial.transform import Rotation

    field_ned = np.array([0.0, 0.0, 48.0]) if field == "along gravity" else FIELD_NED
    t, imu, mag, q, t_gps, gps = rotating_body(field_ned=field_ned, seed=1)
    if field == "zero":
        mag[:] = 0.0
    else:
        # Exactly along gravity: the noise-free body-frame field.
        mag = np.ascontiguousarray(Rotation.from_quat(q[:, [1, 2, 3, 0]]).inv().apply(field_ned))
    # A dead (zero) magnetometer fails the unit checks of the public classes; the core's own
    # handling is what is tested here.
    out = ESTIMATORS[name](check_units=False).process(t, imu, t, mag, t_gps, gps)
    assert all_finite(out)
    disturbed = (out["flags"] & _core.FLAGS["MAG_DISTURBED"]) != 0
    used = (out["flags"] & _core.FLAGS["MAG_USED"]) != 0
    assert disturbed.all() and not used.any()
    assert ((out["flags"] & _core.FLAGS["HEADING_UNINITIALISED"]) != 0).all()
    # The same estimate as without a magnetometer: tilt from gravity, heading from the gyro.
    no_mag = ESTIMATORS[name](check_units=False).process(t, imu, t_gps=t_gps, gps=gps)
    assert np.max(angle_deg(out["quat"], no_mag["quat"])) < 1e-3


@pytest.mark.parametrize("name", NAMES)
def test_streaming_equals_batch_bit_for_bit_with_mixed_rates_and_degenerate_samples(name: str) -> None:
    """One batch call equals the sample-by-sample feed in the driver's documented order, bit for
    bit, with the magnetometer at a third of the IMU rate on its own clock, GPS at 1 Hz, a start
    in free fall, an IMU outage and a run of zero magnetometer readings."""
    t, imu, mag, q, t_gps, gps = rotating_body(n=2500)
    imu[:50, 3:] = 0.0
    t = t.copy()
    t[1200:] += 5.0
    t_gps = np.ascontiguousarray(np.where(t_gps >= 13.0, t_gps + 5.0, t_gps))
    t_mag = np.ascontiguousarray(t[::3] + 0.0037)
    mag = np.ascontiguousarray(mag[::3])
    mag[500:520] = 0.0
    batch = ESTIMATORS[name]().process(t, imu, t_mag, mag, t_gps, gps)
    est = ESTIMATORS[name]()
    im = ig = 0
    rows = []

    def feed(until: float, inclusive: bool) -> None:
        nonlocal im, ig
        due = (lambda x: x <= until) if inclusive else (lambda x: x < until)
        while True:
            m_ok = im < len(t_mag) and due(t_mag[im])
            g_ok = ig < len(t_gps) and due(t_gps[ig])
            if m_ok and (not g_ok or t_mag[im] <= t_gps[ig]):
                est.update_mag(float(t_mag[im]), mag[im].tolist())
                im += 1
            elif g_ok:
                est.update_gps(float(t_gps[ig]), gps[ig, :3].tolist(), gps[ig, 3:].tolist())
                ig += 1
            else:
                return

    for k, tk in enumerate(t.tolist()):
        feed(tk, False)
        est.update_imu(tk, imu[k, :3].tolist(), imu[k, 3:].tolist())
        feed(tk, True)
        rows.append(est.output())
    for key in ("quat", "euler", "gyro_bias", "sigma"):
        assert np.array_equal(np.array([r[key] for r in rows]).view(np.uint64), batch[key].view(np.uint64)), key
    flags = np.array([r["flags"] for r in rows], dtype=np.uint32)
    assert np.array_equal(flags, batch["flags"])
    for flag in ("NOT_INITIALISED", "IMU_GAP", "MAG_DISTURBED", "MAG_USED"):
        assert np.any(flags & _core.FLAGS[flag]), flag


@pytest.mark.parametrize("name", NAMES)
def test_column_major_arrays_are_refused_not_read_as_rows(name: str) -> None:
    """A column-major (Fortran-order) ``imu``, ``mag`` or ``gps`` array (``df.to_numpy()``,
    ``a.T``) was read as if its memory were the rows: every sample scrambled, errors of 179 deg.
    The core refuses one; the public classes convert it (``tests/test_api.py``)."""
    t, imu, mag, q, t_gps, gps = rotating_body(n=300)
    est = ESTIMATORS[name]._CORE()
    for key, kw in [("imu", dict(imu=np.asfortranarray(imu))), ("mag", dict(mag=np.asfortranarray(mag))),
                    ("gps", dict(gps=np.asfortranarray(gps)))]:
        args = {**dict(t_imu=t, imu=imu, t_mag=t, mag=mag, t_gps=t_gps, gps=gps), **kw}
        with pytest.raises(ValueError, match=rf"{key} must be C-contiguous.*np\.ascontiguousarray"):
            est.process(**args)
    # Nothing was consumed by the refused calls: the estimator still takes the first sample.
    out = est.process(t, imu, t, mag, t_gps, gps)
    assert np.array_equal(out["quat"], ESTIMATORS[name]().process(t, imu, t, mag, t_gps, gps)["quat"])


@pytest.mark.parametrize("name", NAMES)
@pytest.mark.parametrize("rate", [1e3, 3e4])
def test_absurd_but_finite_rates_give_finite_output(name: str, rate: float) -> None:
    """Gyro readings of 1000 rad/s and beyond (raw 16-bit counts read as rad/s, say): finite, so
    accepted, though no gyroscope measures them. The Euler filters' linearised covariance grew
    until it overflowed: on this input the MPO's sigma became inf from row 158. The angle
    variances now stop at an overflow guard far above any real run's."""
    n = 1000
    rng = np.random.default_rng(0)
    t = 1.0 + 0.01 * np.arange(n)
    imu = np.ascontiguousarray(np.hstack([rng.normal(0.0, rate, (n, 3)), np.tile([0.0, 0.0, -9.8], (n, 1))]))
    mag = np.ascontiguousarray(np.tile(FIELD_NED, (n, 1)))
    with pytest.raises(LogError, match="rad/s"):  # the public classes refuse such rates...
        ESTIMATORS[name]().process(t, imu, t, mag)
    out = ESTIMATORS[name](check_units=False).process(t, imu, t, mag)  # ...and the core survives them
    assert all_finite(out)
