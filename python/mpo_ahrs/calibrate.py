"""Magnetometer calibration workflow from a sensor log: reference headings, fits, plots, CLI.

Three calibrations (the fits themselves are in :mod:`mpo_ahrs.magcal`):

* :func:`calibrate_harmonic` -- the paper's swinging method: the tilt-compensated magnetic heading
  (6)-(7) against a reference *magnetic* heading (reference true heading minus the declination,
  because the estimators add the declination after the correction (15)). References:
  ``"gps"``, the GPS course above ``min_speed`` (a car: no side slip), sampled at the fix times
  with the magnetic heading interpolated to them (the course is the 1 Hz, noisier series, so the
  100 Hz heading is the one interpolated); ``"ref"``, the log's reference attitude stream (a
  reference INS: for an aircraft, whose course is its track, not its heading), at every
  magnetometer sample. Roll and pitch for (6) come from ``ref`` or from the accelerometer
  (``"accel"``: levelled with the GPS-derived kinematic acceleration of a car removed, 1 s mean).
* :func:`calibrate_ellipsoid` -- the attitude-independent 3-D ellipsoid fit of the raw field. It
  needs the field to sweep a good part of the sphere: a car drive does not (it refuses). Its
  "level" model (also chosen by "auto" then) fits a vehicle that hardly tilts against the
  world-model field's horizontal and vertical strengths, still without any attitude.
* :func:`calibrate_vector` -- attitude-aided: ``m = S C_n^b m_n + b`` against the field the world
  model predicts in the body frame for a known attitude: ``"ref"``, the reference attitude;
  ``"ekf"``, the project's EKF run without the magnetometer (a car: GPS course as heading); or
  ``"gps"``, GPS course plus levelled tilt at the fix times. Determined on a car drive; the
  "level" model fixes the part a car cannot determine (``S_zz``: its ``b_z`` is the effective
  vertical offset ``b_z + (S_zz - 1) m_D``).
* the centred harmonic calibration (``calibrate_harmonic(..., centre=...)``): the level vector
  model's offset removed first, then the five terms of the paper on what remains.

Frames and units: body FRD, NED, field in uT, angles in rad unless a name says ``_deg``.
"""

from __future__ import annotations

import argparse
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from .figures import save_figure
from .log import LogError, SensorLog, Stream
from .magcal import (
    CoverageError,
    EllipsoidCalibration,
    HarmonicCalibration,
    LevelCalibration,
    VectorCalibration,
    fit_ellipsoid,
    fit_ellipsoid_level,
    fit_harmonic,
    fit_vector,
)
from . import _core
from .evaluate import interpolate_quat
from .rotations import euler_to_dcm, quat_to_dcm, quat_to_euler, tilt_from_accel, wrap_pi

__all__ = [
    "magnetic_heading",
    "HarmonicData",
    "harmonic_data",
    "calibrate_harmonic",
    "calibrate_ellipsoid",
    "calibrate_vector",
    "vector_data",
    "expected_field_ned",
    "declination_deg",
    "heading_errors",
    "screen_field",
    "plot_harmonic",
    "plot_field",
    "register_cli",
]

DEG = math.pi / 180.0


# ----------------------------------------------------------------------------------- geometry


def magnetic_heading(m: np.ndarray, roll: np.ndarray | float, pitch: np.ndarray | float) -> np.ndarray:
    """Tilt-compensated magnetic heading (6)-(7), ``atan2(-M_h_y, M_h_x)`` in [0, 2 pi) (rad), of
    body-frame (FRD) field samples ``m`` (n, 3) at roll and pitch (rad; arrays (n,) or scalars),
    computed by the core's measurement model."""
    m = np.ascontiguousarray(np.atleast_2d(np.asarray(m, dtype=float)))
    n = len(m)
    angle = lambda a: np.ascontiguousarray(np.broadcast_to(np.asarray(a, dtype=float), (n,)))  # noqa: E731
    return _core.magnetic_heading(m, angle(roll), angle(pitch))


def _require(log: SensorLog, *kinds: str) -> None:
    """The streams exist, are non-empty and finite (an in-memory log need not be validated)."""
    src = log.meta.get("source", "<memory>")
    for kind in kinds:
        if kind not in log or len(log[kind]) == 0:
            raise LogError(f"{src}: calibration needs a non-empty {kind!r} stream")
        bad = ~np.all(np.isfinite(log[kind].data), axis=1)
        if bad.any():
            i = int(np.argmax(bad))
            raise LogError(f"{src}: {kind} stream: non-finite value at sample {i} (t = {log[kind].t[i]:.3f} s)")


def declination_deg(log: SensorLog, declination: float | None = None, date: Any = None) -> float:
    """Declination (deg, east positive): ``declination`` if given, else the log's
    ``meta["declination_deg"]``, else the world magnetic model at the mean GPS position on
    ``date`` (decimal year or date). Raises ``LogError`` when none of these is available."""
    if declination is not None:
        return float(declination)
    if log.meta.get("declination_deg") is not None:
        return float(log.meta["declination_deg"])
    return _world_model(log, date, "the declination (pass --declination-deg)").declination_deg


def expected_field_ned(log: SensorLog, field_ned: Sequence[float] | None = None, date: Any = None) -> np.ndarray:
    """Expected Earth field (3,) uT NED: ``field_ned`` if given, else ``meta["earth_field_ned_uT"]``,
    else the world magnetic model at the mean GPS position on ``date``."""
    if field_ned is not None:
        return np.asarray(field_ned, dtype=float).reshape(3)
    if log.meta.get("earth_field_ned_uT") is not None:
        return np.asarray(log.meta["earth_field_ned_uT"], dtype=float).reshape(3)
    return _world_model(log, date, "the expected field (pass --field-ned or --date)").field_ned


def _world_model(log: SensorLog, date: Any, what: str):
    from .geomag import earth_field

    src = log.meta.get("source", "<memory>")
    if date is None or "gps" not in log or len(log["gps"]) == 0:
        raise LogError(f"{src}: cannot determine {what}: the log has no metadata for it "
                       "and no GPS position with a date for the world magnetic model")
    lat, lon, alt = np.median(log["gps"].data[:, :3], axis=0)
    try:
        return earth_field(float(lat), float(lon), float(alt), date)
    except ValueError as e:
        raise LogError(f"{src}: {e}") from None


def _levelled_tilt(log: SensorLog, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Roll and pitch (rad) at ``t`` from the accelerometer averaged over 1 s. For a car the
    kinematic acceleration ``omega x v_b + (dV/dt) x_b`` with ``v_b = (V, 0, 0)`` (no side slip;
    the core's ``kinematic_accel``) is removed first, V and dV/dt from the GPS speed; other
    vehicles are levelled uncompensated (wrong in turns: use the reference attitude instead)."""
    imu = log["imu"]
    f = imu.data[:, 3:6].copy()
    if log.meta.get("vehicle") == "car" and "gps" in log and len(log["gps"]) > 1:
        g = log["gps"]
        speed = np.linalg.norm(g.data[:, 3:6], axis=1)
        v_b = np.zeros((len(imu), 3))
        v_b[:, 0] = np.interp(imu.t, g.t, speed)
        a_long = np.interp(imu.t, g.t, np.gradient(speed, g.t))
        f -= _core.kinematic_accel(np.ascontiguousarray(imu.data[:, 0:3]), v_b, a_long)
    fs = np.column_stack([_centred_mean(imu.t, f[:, i], 1.0) for i in range(3)])
    roll, pitch = tilt_from_accel(fs)
    return np.interp(t, imu.t, roll), np.interp(t, imu.t, pitch)


def _centred_mean(t: np.ndarray, x: np.ndarray, window_s: float) -> np.ndarray:
    """Centred moving mean of ``x`` over ``window_s`` (s) of samples at times ``t``; samples at the
    edges average the fewer points they have rather than zeros."""
    dt = float(np.median(np.diff(t))) if len(t) > 1 else 1.0
    kernel = np.ones(max(1, int(round(window_s / dt))))
    return np.convolve(x, kernel, mode="same") / np.convolve(np.ones(len(x)), kernel, mode="same")


def _roll_pitch(log: SensorLog, t: np.ndarray, source: str) -> tuple[np.ndarray, np.ndarray]:
    if source == "ref":
        if "ref" not in log or len(log["ref"]) == 0:
            raise LogError(f"{log.meta.get('source', '<memory>')}: roll and pitch from the reference attitude need a "
                           "'ref' stream, which the log lacks: level with the accelerometer instead, roll_pitch='accel' "
                           "(command line: --roll-pitch accel)")
        _require(log, "ref")
        roll, pitch, _ = quat_to_euler(interpolate_quat(log["ref"].t, log["ref"].data, t))
        return roll, pitch
    if source == "accel":
        _require(log, "imu")
        return _levelled_tilt(log, t)
    raise LogError(f"roll_pitch must be 'ref' or 'accel', got {source!r}")


#: Fewest GPS fixes above the speed threshold worth fitting: the harmonic model's five terms.
MIN_COURSE_FIXES = 5


def _gps_course(log: SensorLog, min_speed: float) -> tuple[np.ndarray, np.ndarray]:
    """GPS fix times (s, corrected for ``meta["gps_latency_s"]``) and course (rad) above
    ``min_speed`` (m/s). Raises ``LogError`` naming the threshold when fewer than
    ``MIN_COURSE_FIXES`` fixes reach it."""
    _require(log, "gps")
    g = log["gps"]
    vn, ve = g.data[:, 3], g.data[:, 4]
    speed = np.hypot(vn, ve)
    ok = speed >= min_speed
    if np.count_nonzero(ok) < MIN_COURSE_FIXES:
        raise LogError(
            f"{log.meta.get('source', '<memory>')}: only {np.count_nonzero(ok)} of {len(g)} GPS fixes reach the course "
            f"speed threshold min_speed = {min_speed:g} m/s (command line: --min-speed), at least {MIN_COURSE_FIXES} "
            f"needed; the GPS speed is {np.median(speed):.1f} m/s median, {speed.max():.1f} m/s at most: lower "
            f"--min-speed towards the drive's speed (the course is unreliable below 2-3 m/s) or drive faster")
    t = g.t[ok] - float(log.meta.get("gps_latency_s", 0.0) or 0.0)
    return t, np.mod(np.arctan2(ve[ok], vn[ok]), 2.0 * math.pi)


def _at(t_src: np.ndarray, angle: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Angles (rad) interpolated to ``t`` through their unwrapped series, in [0, 2 pi)."""
    return np.mod(np.interp(t, t_src, np.unwrap(angle)), 2.0 * math.pi)


def _inside(t_src: np.ndarray, t: np.ndarray) -> np.ndarray:
    return (t >= t_src[0]) & (t <= t_src[-1])


# ----------------------------------------------------------------------------------- harmonic


@dataclass
class HarmonicData:
    """Pairs of the harmonic fit: ``t`` (s), ``psi_hat`` the tilt-compensated magnetic heading,
    ``psi_ref`` the reference magnetic heading, ``pitch`` (rad); ``describe`` names the sources."""

    t: np.ndarray
    psi_hat: np.ndarray
    psi_ref: np.ndarray
    pitch: np.ndarray
    describe: str


def harmonic_data(log: SensorLog, reference: str = "gps", min_speed: float = 5.0, roll_pitch: str = "ref",
                  declination: float | None = None, date: Any = None,
                  offset: np.ndarray | None = None) -> HarmonicData:
    """The (magnetic heading, reference magnetic heading) pairs of a log; see the module doc.
    ``offset`` (3,) uT is subtracted from the raw field first (the centred method)."""
    _require(log, "mag")
    mag = log["mag"]
    if offset is not None:
        mag = Stream("mag", mag.t, mag.data - np.asarray(offset, float))
    dec = declination_deg(log, declination, date)
    if reference == "gps":
        t_course, course = _gps_course(log, min_speed)
        keep = _inside(mag.t, t_course)
        t, course = t_course[keep], course[keep]
        roll, pitch = _roll_pitch(log, mag.t, roll_pitch)
        psi_hat = _at(mag.t, magnetic_heading(mag.data, roll, pitch), t)
        pitch_t = np.interp(t, mag.t, pitch)
        psi_ref = np.mod(course - dec * DEG, 2.0 * math.pi)
        what = (f"reference GPS course at the fixes with speed >= {min_speed:g} m/s (magnetic heading "
                f"interpolated to the fix times)")
        return HarmonicData(t, psi_hat, psi_ref, pitch_t, f"{what}; roll/pitch {roll_pitch}; "
                            f"magnetic = true - declination {dec:.3f} deg")
    if reference == "ref":
        _require(log, "ref")
        keep = _inside(log["ref"].t, mag.t)
        t, m = mag.t[keep], mag.data[keep]
        roll_r, pitch_r, yaw = quat_to_euler(interpolate_quat(log["ref"].t, log["ref"].data, t))
        roll, pitch = (roll_r, pitch_r) if roll_pitch == "ref" else _roll_pitch(log, t, roll_pitch)
        psi_ref = np.mod(yaw - dec * DEG, 2.0 * math.pi)
        return HarmonicData(t, magnetic_heading(m, roll, pitch), psi_ref, pitch,
                            f"reference heading from the log's reference attitude 'ref' "
                            f"({log.meta.get('reference', 'reference INS')}), not the GPS course; "
                            f"roll/pitch {roll_pitch}; magnetic = true - declination {dec:.3f} deg")
    raise LogError(f"reference must be 'gps' or 'ref', got {reference!r}")


def calibrate_harmonic(log: SensorLog, reference: str = "gps", min_speed: float = 5.0, roll_pitch: str = "ref",
                       declination: float | None = None, date: Any = None, centre: str | None = None,
                       field_ned: Sequence[float] | None = None, **limits: float) -> HarmonicCalibration:
    """Harmonic (swinging) calibration of the magnetic heading, fitted on a log.

    Five terms correct the magnetic heading as a function of itself and of the pitch. With
    ``centre`` None (the paper's method) they must represent the whole hard iron: a level error
    ``asin(r sin(...))`` with ``r = |b_h| / H``, whose third and higher harmonics they cannot,
    and for ``r >= 1`` the measured heading does not go round. The centred method first fits an
    offset (the horizontal hard iron and the effective vertical offset) and removes it from the
    field; the five terms then model only what remains. The result's ``span.source`` records the
    log and the sources used.

    Args:
        log: A log with magnetometer and IMU streams, and GPS or a reference attitude.
        reference: The reference heading: "gps" (the course over ground above ``min_speed``) or
            "ref" (the log's reference attitude).
        min_speed: Speed above which the GPS course is used, m/s.
        roll_pitch: Roll and pitch from "ref" (the reference attitude) or "accel" (the levelled
            accelerometer).
        declination: Degrees east (default: the log's, else the world model at its GPS
            position).
        date: The date of the world model (default: the log's, else today).
        centre: None for the paper's method; "level" for the attitude-independent level
            ellipsoid (a drive in circles suffices, whatever the speed); "gps", "ekf" or "ref"
            for the level vector model with that attitude. Both need the Earth field.
        field_ned: The Earth field, µT NED (default: the log's metadata, else the world model at
            the GPS position on ``date``).
        **limits: Thresholds of the excitation test (see ``mpo_ahrs.magcal.fit_harmonic``).

    Returns:
        The calibration; ``to_json(path)`` writes it, ``estimate(..., mag_cal=...)`` applies it.

    Raises:
        LogError: The drive cannot determine the model (too few heading sectors at speed, a
            poor conditioning...), with the reason.
    """
    offset = None
    if centre == "level":
        offset = calibrate_ellipsoid(log, model="level", field_ned=field_ned, date=date).offset
        what = "of the level ellipsoid (attitude independent)"
    elif centre is not None:
        offset = calibrate_vector(log, centre, min_speed, field_ned=field_ned, date=date, model="level").offset
        what = f"of the level vector model (attitude {centre})"
    d = harmonic_data(log, reference, min_speed, roll_pitch, declination, date, offset)
    if offset is not None:
        d.describe += f"; centred: offset {np.round(offset, 2).tolist()} uT {what} removed first"
    return _fit(log, d, offset, **limits)


def _fit(log: SensorLog, d: HarmonicData, offset: np.ndarray | None = None, **limits: float) -> HarmonicCalibration:
    src = log.meta.get("source", "<memory>")
    try:
        return fit_harmonic(d.psi_hat, d.psi_ref, t=d.t, source=f"{src} [{d.describe}]", offset=offset, **limits)
    except ValueError as e:
        raise LogError(f"{src}: {e}{_excitation_hint(d, offset, limits) if 'excitation' in str(e) else ''}") from None


def _excitation_hint(d: HarmonicData, offset: np.ndarray | None, limits: dict[str, float]) -> str:
    """What to change when the headings do not determine the fit: the reference heading's
    coverage tells a drive without enough turns from a magnetometer whose heading cannot go round."""
    from . import _core

    weight = float(limits.get("min_sector_weight", 3.0))
    need = int(limits.get("min_sectors", 8))
    ref_sectors, _ = _core.heading_coverage(np.asarray(d.psi_ref, float), weight)
    if ref_sectors >= need:
        if offset is None:
            return (f". The reference heading went round ({ref_sectors} of 12 sectors) but the magnetometer's did not: "
                    "its hard iron is comparable to or larger than the horizontal field, so the heading it measures "
                    "cannot go round. Remove the offset first: centre='level' (command line: --centre level, which "
                    "needs the Earth field: --field-ned N,E,D, --date for the world model, or the log's metadata)")
        return (f". The reference heading went round ({ref_sectors} of 12 sectors) but the centred magnetometer "
                "heading still did not: the offset removed does not fit this drive (check --field-ned / --date, or "
                "try another --centre)")
    return (f". The reference heading itself covers only {ref_sectors} of 12 sectors with at least {weight:g} "
            f"samples each: drive full circles (and more of them), lower min_sector_weight (command line: "
            f"--min-sector-weight, default 3) when a 1 Hz course crosses each sector with only one or two fixes, or "
            f"lower --min-speed if slow parts of the turns were left out")


# ---------------------------------------------------------------------------------- ellipsoid


def calibrate_ellipsoid(log: SensorLog, model: str = "auto", robust: bool = True,
                        expected_strength: float | None = None, field_ned: Sequence[float] | None = None,
                        date: Any = None, level_fallback: bool = True, **options: Any) -> EllipsoidCalibration:
    """Attitude-independent ellipsoid calibration of the log's magnetometer (hard and soft iron).

    Args:
        log: A log with a magnetometer stream.
        model: "sym" (symmetric soft iron), "diag", "eye" (hard iron only), "level" (a vehicle
            that hardly tilts: needs the Earth field) or "auto" (the 3-D fit; "level" instead
            when the samples cover too little of the sphere and the field is known, said in the
            result's ``span.source``).
        robust: Down-weight outliers in the fit.
        expected_strength: The field's strength, µT, for the 3-D models (default: the norm of
            the log's expected field when its metadata has one).
        field_ned: The Earth field, µT NED, for "level" (default: the log's metadata, else the
            world model at the GPS position on ``date``).
        date: The date of the world model (default: the log's, else today).
        level_fallback: With "auto", allow the fall-back to "level".
        **options: Passed to the fit (``mpo_ahrs.magcal``).

    Returns:
        The calibration; ``to_json(path)`` writes it, ``estimate(..., mag_cal=...)`` applies it.

    Raises:
        LogError: The samples cannot determine the model, with the reason.
    """
    _require(log, "mag")
    mag = log["mag"]
    src = log.meta.get("source", "<memory>")
    if model == "level":
        return _level(log, robust, field_ned, date, "", **options)
    if expected_strength is None and log.meta.get("earth_field_ned_uT") is not None:
        expected_strength = float(np.linalg.norm(log.meta["earth_field_ned_uT"]))
    if expected_strength is not None:
        options["expected_strength"] = float(expected_strength)
    try:
        return fit_ellipsoid(mag.data, model, robust, t=mag.t, source=src, **options)
    except ValueError as e:
        if model != "auto" or not level_fallback or not isinstance(e, CoverageError):
            raise LogError(f"{src}: {e}") from None
        try:
            expected_field_ned(log, field_ned, date)
        except LogError:
            raise LogError(f"{src}: {e} (a vehicle that hardly tilts can use the level model, which needs the "
                           "Earth field: pass --field-ned N,E,D or --date with a GPS stream)") from None
        options.pop("expected_strength", None)  # the level model takes the strength from the field
        try:
            return _level(log, robust, field_ned, date, f"auto: the 3-D fit was refused ({e}); ", **options)
        except LogError as level_error:
            raise LogError(f"{src}: {e}; and the level model: {str(level_error).split(': ', 1)[-1]}") from None


def _level(log: SensorLog, robust: bool, field_ned: Sequence[float] | None, date: Any, note: str,
           **options: Any) -> LevelCalibration:
    mag = log["mag"]
    src = log.meta.get("source", "<memory>")
    f = expected_field_ned(log, field_ned, date)
    if not robust:
        options["k_mad"] = math.inf
    source = (f"{src} [{note}level model, attitude independent, against the Earth field "
              f"{np.round(f, 2).tolist()} uT NED]")
    try:
        return fit_ellipsoid_level(mag.data, f, t=mag.t, source=source, **options)
    except ValueError as e:
        raise LogError(f"{src}: {e}") from None


# ------------------------------------------------------------------------------------- vector


def vector_data(log: SensorLog, attitude: str = "ref", min_speed: float = 5.0,
                field_ned: Sequence[float] | None = None,
                date: Any = None) -> tuple[np.ndarray, np.ndarray, np.ndarray, str]:
    """``(t, m, m_expected, describe)`` for :func:`calibrate_vector`: raw field samples and the
    expected body-frame field ``C_n^b m_n`` (uT). ``attitude``: "ref" (the reference attitude at
    every magnetometer sample), "ekf" (the magnetometer-free EKF, see ``_magfree_attitude``) or
    "gps" (the GPS course as true heading, since the world-model field
    is in the true NED frame, with the levelled accelerometer tilt, at the fix times above
    ``min_speed``; the field interpolated to them)."""
    _require(log, "mag")
    mag = log["mag"]
    m_n = expected_field_ned(log, field_ned, date)
    if attitude == "ref":
        _require(log, "ref")
        keep = _inside(log["ref"].t, mag.t)
        t, m = mag.t[keep], mag.data[keep]
        c_bn = quat_to_dcm(interpolate_quat(log["ref"].t, log["ref"].data, t))
        what = f"attitude from the reference 'ref' ({log.meta.get('reference', 'reference INS')})"
    elif attitude == "ekf":
        _require(log, "imu", "gps")
        t_imu, q = _magfree_attitude(log)
        keep = _inside(t_imu, mag.t)
        t, m = mag.t[keep], mag.data[keep]
        c_bn = quat_to_dcm(interpolate_quat(t_imu, q, t))
        what = "attitude from the project's EKF without magnetometer (GPS course, GPS-aided levelling)"
    elif attitude == "gps":
        t_c, course = _gps_course(log, min_speed)
        keep = _inside(mag.t, t_c)
        t, course = t_c[keep], course[keep]
        roll, pitch = _levelled_tilt(log, t)
        m = np.column_stack([np.interp(t, mag.t, mag.data[:, k]) for k in range(3)])
        c_bn = euler_to_dcm(roll, pitch, course)
        what = f"attitude from the GPS course (speed >= {min_speed:g} m/s) and the levelled accelerometer"
    else:
        raise LogError(f"attitude must be 'ref', 'ekf' or 'gps', got {attitude!r}")
    # C_n^b m_n = (C_b^n)^T m_n.
    expected = np.einsum("nji,j->ni", c_bn, m_n)
    return t, m, expected, f"{what}; expected field {np.round(m_n, 2).tolist()} uT NED"


def _magfree_attitude(log: SensorLog) -> tuple[np.ndarray, np.ndarray]:
    """IMU times (s) and body-to-NED quaternions of the EKF run without the magnetometer, only
    where its heading is initialised (from the GPS course: this needs a vehicle whose course is
    its heading, a car)."""
    from .estimate import estimate

    if not log.meta.get("gps_course_is_heading", log.meta.get("vehicle") == "car"):
        raise LogError(f"{log.meta.get('source', '<memory>')}: attitude 'ekf' needs a vehicle whose GPS course "
                       "is its heading (a car); use the reference attitude ('ref')")
    _, res = estimate(log, "ekf", settings={"use_mag": False})
    ok = (res.flags & (_core.FLAGS["HEADING_UNINITIALISED"] | _core.FLAGS["NOT_INITIALISED"])) == 0
    return res.t[ok], res.quat[ok]


def calibrate_vector(log: SensorLog, attitude: str = "ref", min_speed: float = 5.0,
                     field_ned: Sequence[float] | None = None, date: Any = None,
                     **options: Any) -> VectorCalibration:
    """Attitude-aided vector calibration ``m = S C_n^b m_n + b`` of the log's magnetometer.

    Args:
        log: A log with a magnetometer stream and what ``attitude`` needs.
        attitude: Where the attitude ``C_n^b`` comes from: "ref" (the log's reference), "gps"
            (the GPS course above ``min_speed`` with the levelled accelerometer's tilt) or "ekf"
            (the EKF run without the magnetometer).
        min_speed: Speed above which the GPS course is used, m/s.
        field_ned: The Earth field ``m_n``, µT NED (default: the log's metadata, else the world
            model at the GPS position on ``date``).
        date: The date of the world model (default: the log's, else today).
        **options: Passed to the fit (``mpo_ahrs.magcal.fit_vector``), e.g. ``model="level"``
            for a car: symmetric ``S`` with ``S_zz = 1`` and ``b_z`` the effective vertical
            offset, the part of the vertical distortion a vehicle that hardly tilts determines.

    Returns:
        The calibration; ``to_json(path)`` writes it, ``estimate(..., mag_cal=...)`` applies it.

    Raises:
        LogError: A poor excitation or conditioning, too many outliers..., with the reason.
    """
    t, m, expected, what = vector_data(log, attitude, min_speed, field_ned, date)
    src = log.meta.get("source", "<memory>")
    try:
        return fit_vector(m, expected, t=t, source=f"{src} [{what}]", reference=what, **options)
    except ValueError as e:
        raise LogError(f"{src}: {e}") from None


# --------------------------------------------------------------------------------- evaluation


def heading_errors(log: SensorLog, cal: HarmonicCalibration | EllipsoidCalibration | None = None,
                   declination: float | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Magnetic heading error of a calibration on a log, judged against its reference attitude:
    ``(t, wrap(psi_ref - psi_cal))`` (s, rad) at the magnetometer samples inside the ``ref`` span,
    ``psi_ref`` the reference yaw minus the declination, ``psi_cal`` the heading (6)-(7)
    tilt-compensated with the *reference* roll and pitch (so only the calibration is judged) of
    the raw field (``cal`` None), of the harmonic-corrected heading, or of the corrected field."""
    _require(log, "mag", "ref")
    mag = log["mag"]
    keep = _inside(log["ref"].t, mag.t)
    t, m = mag.t[keep], mag.data[keep]
    roll, pitch, yaw = quat_to_euler(interpolate_quat(log["ref"].t, log["ref"].data, t))
    if isinstance(cal, EllipsoidCalibration):
        m = cal.apply(m)
    if isinstance(cal, HarmonicCalibration):
        m = m - cal.offset
    psi = magnetic_heading(m, roll, pitch)
    if isinstance(cal, HarmonicCalibration):
        psi = cal.apply(psi)
    dec = declination_deg(log, declination) * DEG
    return t, wrap_pi(yaw - dec - psi)


def screen_field(log: SensorLog, cal: EllipsoidCalibration, max_dev_pct: float = 0.5, window_s: float = 1.0,
                 hold_s: float = 10.0) -> SensorLog:
    """The log with its magnetometer samples calibrated by ``cal`` and those inconsistent with a
    constant field removed: where the calibrated norm, averaged over ``window_s`` (centred, so
    offline only), departs from the field strength by more than ``max_dev_pct`` %, and for
    ``hold_s`` after (a switched load or a passing vehicle changes the norm for most, not all, of
    its duration). A stopgap for the field-consistency gate the estimators do not have yet; the
    returned log carries the calibrated field, so estimate it without ``mag_cal``."""
    _require(log, "mag")
    mag = log["mag"]
    h = cal.apply(mag.data)
    dev = np.linalg.norm(h, axis=1) / cal.field_strength - 1.0
    smooth = _centred_mean(mag.t, dev, window_s)
    flagged = np.abs(smooth) > max_dev_pct / 100.0
    # Time of the latest flagged sample at or before each sample.
    last = np.maximum.accumulate(np.where(flagged, np.arange(len(dev)), -1))
    held = (last >= 0) & (mag.t - mag.t[np.maximum(last, 0)] <= hold_s)
    out = SensorLog(dict(log.streams), dict(log.meta))
    out.add("mag", mag.t[~held], h[~held])
    out.meta["mag_screened"] = {"max_dev_pct": max_dev_pct, "window_s": window_s, "hold_s": hold_s,
                                "removed": int(held.sum())}
    return out


# -------------------------------------------------------------------------------------- plots


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def plot_harmonic(data: HarmonicData, cal: HarmonicCalibration, out_dir: str | Path) -> list[Path]:
    """The paper's Figs. 4-5 for a harmonic fit: heading error against magnetic heading before
    (with the fitted curve (8)) and after calibration, and the error over time before/after; plus
    the residual against pitch. Writes ``harmonic_error_vs_heading.png``,
    ``harmonic_error_vs_time.png`` and ``harmonic_residual_vs_pitch.png`` into ``out_dir``."""
    plt = _pyplot()
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    before = np.degrees(wrap_pi(data.psi_ref - data.psi_hat))
    after = np.degrees(wrap_pi(data.psi_ref - cal.apply(data.psi_hat)))
    grid = np.linspace(0.0, 2.0 * math.pi, 721)
    rms = lambda e: float(np.sqrt(np.mean(e**2)))  # noqa: E731

    fig, ax = plt.subplots(2, 1, figsize=(8, 7), sharex=True)
    ax[0].plot(np.degrees(data.psi_hat), before, ".", ms=2, alpha=0.4, label=f"before (RMS {rms(before):.2f} deg)")
    ax[0].plot(np.degrees(grid), np.degrees(cal.correction(grid)), "r-", lw=2, label="fitted model (8)")
    ax[1].plot(np.degrees(data.psi_hat), after, ".", ms=2, alpha=0.4, color="C2",
               label=f"after (RMS {rms(after):.2f} deg)")
    for a in ax:
        a.set_ylabel("heading error (deg)")
        a.grid(True, alpha=0.3)
        a.legend(loc="upper right")
    ax[1].set_xlabel("magnetic heading (deg)")
    ax[0].set_title("Heading error vs heading (harmonic / swinging calibration)")
    p1 = save_figure(fig, out / "harmonic_error_vs_heading.png")

    fig, ax = plt.subplots(figsize=(9, 4))
    ax.plot(data.t, before, ".", ms=2, alpha=0.4, label="before")
    ax.plot(data.t, after, ".", ms=2, alpha=0.6, label="after")
    ax.set_xlabel("time (s)")
    ax.set_ylabel("heading error (deg)")
    ax.set_title("Heading error over time")
    ax.grid(True, alpha=0.3)
    ax.legend()
    p2 = save_figure(fig, out / "harmonic_error_vs_time.png")

    # The heading-only model cannot follow errors that depend on the tilt (the vertical hard iron).
    fig, ax = plt.subplots(figsize=(6, 4))
    ax.plot(np.degrees(data.pitch), after, ".", ms=2, alpha=0.5, color="C2")
    ax.set_xlabel("pitch (deg)")
    ax.set_ylabel("heading error after calibration (deg)")
    ax.set_title("Residual vs pitch")
    ax.grid(True, alpha=0.3)
    p3 = save_figure(fig, out / "harmonic_residual_vs_pitch.png")
    return [p1, p2, p3]


def plot_field(m: np.ndarray, cal: EllipsoidCalibration, out_dir: str | Path, max_points: int = 6000) -> Path:
    """Raw and calibrated field clouds (uT) in the three body-plane projections with the circle of
    the field strength (the sphere's outline; for the level model also the horizontal strength's
    circle). Writes ``<kind>_field_clouds.png``."""
    plt = _pyplot()
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    step = max(1, len(m) // max_points)
    raw = np.asarray(m, dtype=float)[::step]
    cor = cal.apply(raw)
    r = cal.field_strength
    circle = np.linspace(0, 2 * math.pi, 361)
    fig, ax = plt.subplots(1, 3, figsize=(13, 4.6))
    for a, (i, j) in zip(ax, ((0, 1), (0, 2), (1, 2))):
        a.plot(raw[:, i], raw[:, j], ".", ms=1.5, alpha=0.4, label="raw")
        a.plot(cor[:, i], cor[:, j], ".", ms=1.5, alpha=0.4, label="calibrated")
        a.plot(r * np.cos(circle), r * np.sin(circle), "k-", lw=1, label=f"sphere |m| = {r:.1f} uT")
        a.set_xlabel(f"m_{'xyz'[i]} (uT)")
        a.set_ylabel(f"m_{'xyz'[j]} (uT)")
        a.set_aspect("equal", adjustable="datalim")
        a.grid(True, alpha=0.3)
    if isinstance(cal, LevelCalibration):
        # A level vehicle's calibrated field is the sphere's section at h_z = D: a circle of radius H.
        ax[0].plot(cal.horizontal_uT * np.cos(circle), cal.horizontal_uT * np.sin(circle), "k--", lw=1,
                   label=f"level: |h_xy| = H = {cal.horizontal_uT:.1f} uT")
    ax[0].legend(loc="upper right", fontsize=8)
    fig.suptitle(f"{cal.kind} calibration: field norm RMS {cal.before['rms_pct']:.2f} % -> "
                 f"{cal.after['rms_pct']:.2f} % of {r:.1f} uT")
    p = save_figure(fig, out / f"{cal.kind}_field_clouds.png")
    return p


# ---------------------------------------------------------------------------------------- CLI


def _read(a: argparse.Namespace):
    from .io import read_log

    return read_log(a.log, required=("mag",), mapping=a.mapping)


def _print_span(cal: Any) -> None:
    s = cal.span
    span = "" if s.t_start is None else f", t {s.t_start:.1f}-{s.t_end:.1f} s"
    print(f"  data: {s.n_samples} samples{span}; {s.source}")
    print("  coverage: " + ", ".join(f"{k} {v:.4g}" for k, v in s.coverage.items()))


def _cmd_harmonic(a: argparse.Namespace) -> int:
    log = _read(a)
    limits = {} if a.min_sector_weight is None else {"min_sector_weight": a.min_sector_weight}
    roll_pitch = a.roll_pitch or ("ref" if "ref" in log and len(log["ref"]) else "accel")
    cal = calibrate_harmonic(log, a.reference, a.min_speed, roll_pitch, a.declination_deg, a.date, a.centre,
                             a.field_ned, **limits)
    cal.to_json(a.output)
    coef = ", ".join(f"{n} {math.degrees(c):+.3f}" for n, c in zip("ABCDE", cal.coefficients))
    print(f"wrote {a.output}: harmonic calibration, coefficients (deg): {coef}")
    if a.centre:
        how = "level ellipsoid" if a.centre == "level" else f"level vector model, attitude {a.centre}"
        print(f"  centred: field offset {np.round(cal.offset, 3).tolist()} uT removed first ({how})")
    print(f"  RMS heading error on the fitted data: {math.degrees(cal.rms_before):.2f} deg before, "
          f"{math.degrees(cal.rms_residual):.2f} deg after")
    _print_span(cal)
    if a.plots:
        data = harmonic_data(log, a.reference, a.min_speed, roll_pitch, a.declination_deg, a.date, cal.offset)
        for p in plot_harmonic(data, cal, a.plots):
            print(f"  plot: {p}")
    return 0


def _print_field_cal(cal: EllipsoidCalibration, output: str) -> None:
    print(f"wrote {output}: {cal.kind} calibration (model {cal.model}), field strength {cal.field_strength:.2f} uT")
    print(f"  hard-iron offset (uT): {np.round(cal.offset, 3).tolist()}")
    print(f"  soft-iron matrix S: {np.round(cal.soft_iron, 4).tolist()}")
    print(f"  field norm vs strength: RMS {cal.before['rms_pct']:.2f} % -> {cal.after['rms_pct']:.2f} %, "
          f"max {cal.before['max_pct']:.2f} % -> {cal.after['max_pct']:.2f} %; {cal.n_inliers} inliers")
    _print_span(cal)


def _cmd_ellipsoid(a: argparse.Namespace) -> int:
    log = _read(a)
    cal = calibrate_ellipsoid(log, a.model, not a.no_robust, a.strength, a.field_ned, a.date)
    cal.to_json(a.output)
    _print_field_cal(cal, a.output)
    if isinstance(cal, LevelCalibration):
        if a.model == "auto":
            print("  model auto: the 3-D fit was refused for coverage; fitted the level model instead (see data)")
        print(f"  level model against H {cal.horizontal_uT:.2f} uT, D {cal.down_uT:.2f} uT ({cal.refinement}); "
              f"S_zz fixed to 1, b_z is the effective vertical offset b_z + (S_zz - 1) D; norm residual "
              f"{cal.residual_rms_uT:.3f} uT RMS")
    if a.plots:
        print(f"  plot: {plot_field(log['mag'].data, cal, a.plots)}")
    return 0


def _cmd_vector(a: argparse.Namespace) -> int:
    log = _read(a)
    cal = calibrate_vector(log, a.attitude, a.min_speed, a.field_ned, a.date, model=a.model)
    cal.to_json(a.output)
    _print_field_cal(cal, a.output)
    c = cal.conditioning
    print(f"  conditioning: expected-field spread {np.round(c['spread_uT'], 3).tolist()} uT, condition number "
          f"{c['cond']:.3g}, predicted 1-sigma |b| {c['sigma_offset_uT']:.3g} uT; vector residual "
          f"{cal.residual_rms_uT:.3f} uT RMS")
    if a.plots:
        print(f"  plot: {plot_field(log['mag'].data, cal, a.plots)}")
    return 0


def _field(text: str) -> list[float]:
    try:
        v = [float(x) for x in text.split(",")]
    except ValueError:
        v = []
    if len(v) != 3:
        raise argparse.ArgumentTypeError(f"expected N,E,D in uT, got {text!r}")
    return v


def _date(text: str) -> Any:
    """A decimal year (2024.5) or an ISO date (2024-06-30)."""
    import datetime

    try:
        return float(text)
    except ValueError:
        pass
    try:
        return datetime.date.fromisoformat(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a decimal year (2024.5) or a date YYYY-MM-DD, got {text!r}") from None


def register_cli(subparsers: Any) -> None:
    """Add ``mpo-ahrs calibrate {harmonic,ellipsoid,vector} LOG -o cal.json``."""
    c = subparsers.add_parser(
        "calibrate", help="fit a magnetometer calibration from a log (JSON artefact for estimate --mag-cal)",
        description="Magnetometer calibration from a log. harmonic: the paper's swinging method (heading "
        "error vs heading, 5 Fourier terms) against the GPS course or a reference attitude; ellipsoid: "
        "attitude-independent hard/soft iron from the raw field (needs the sensor turned through much of "
        "the sphere, or --model level for a vehicle that hardly tilts, against the Earth field); vector: "
        "hard/soft iron against the world-model field rotated by a known attitude (works on a car drive). Poor data are refused with an explanation (exit code 2).")
    sub = c.add_subparsers(dest="calibration", required=True)

    def common(p: argparse.ArgumentParser) -> None:
        from .cli import add_log_arguments

        add_log_arguments(p, "input log (our .csv/.h5 or a supported foreign format)")
        p.add_argument("-o", "--output", required=True, help="calibration artefact to write (.json)")
        p.add_argument("--plots", metavar="DIR", default=None, help="write the diagnostic plots (PNG) into DIR")

    h = sub.add_parser("harmonic", help="swinging / harmonic heading calibration (the paper's five-term heading correction)")
    common(h)
    h.add_argument("--reference", choices=["gps", "ref"], default="gps",
                   help="reference heading: gps = GPS course (a car; no side slip), ref = the log's reference "
                   "attitude (a reference INS; use it for aircraft, whose course is the track) (default gps)")
    h.add_argument("--min-speed", type=float, default=5.0,
                   help="with --reference gps: the GPS course is used at fixes at or above this speed, m/s; lower it for "
                   "a slow calibration drive (the course is unreliable below 2-3 m/s) (default 5)")
    h.add_argument("--roll-pitch", choices=["ref", "accel"], default=None,
                   help="roll/pitch for the tilt compensation: the reference attitude or the levelled "
                   "accelerometer (default: ref if the log has a reference attitude, else accel)")
    h.add_argument("--declination-deg", type=float, default=None,
                   help="magnetic declination, deg east (default: from the log's metadata, else the world magnetic "
                   "model at the log's GPS position with --date)")
    h.add_argument("--centre", choices=["level", "gps", "ekf", "ref"], default=None,
                   help="centred method: first fit and remove the hard iron, then the five terms model only the soft "
                   "iron; needed when the hard iron is near or above the horizontal field (the measured heading then "
                   "does not go round). level = the attitude-independent level ellipsoid (a drive in circles); gps, "
                   "ekf, ref = the level vector model with that attitude (course + levelled tilt, our EKF without "
                   "magnetometer, the reference). Needs the Earth field (--field-ned, --date or the log's metadata) "
                   "(default: the paper's method, no centring)")
    h.add_argument("--field-ned", type=_field, default=None, metavar="N,E,D",
                   help="with --centre: expected Earth field, uT NED (default: the log's metadata, else the world "
                   "magnetic model at the log's GPS position with --date)")
    h.add_argument("--date", type=_date, default=None,
                   help="date of the drive for the world magnetic model (decimal year 2024.5 or YYYY-MM-DD): the field "
                   "for --centre and the declination, where the log's metadata has neither")
    h.add_argument("--min-sector-weight", type=float, default=None,
                   help="a 30-degree heading sector counts as covered with at least this many samples (default 3); a 1 Hz "
                   "course crosses a sector of a quick turn with one or two fixes")
    h.set_defaults(func=_cmd_harmonic)

    e = sub.add_parser("ellipsoid", help="attitude-independent hard/soft-iron ellipsoid fit")
    common(e)
    e.add_argument("--model", choices=["auto", "sym", "diag", "eye", "level"], default="auto",
                   help="soft-iron model (MATLAB magcal names; eye = sphere fit; level = a vehicle that hardly tilts, "
                   "against the Earth field's horizontal and vertical strengths; auto falls back to level when the "
                   "3-D fit is refused for coverage and the field is known) (default auto)")
    e.add_argument("--field-ned", type=_field, default=None, metavar="N,E,D",
                   help="level model: expected Earth field, uT NED (default: log metadata, else the WMM with --date)")
    e.add_argument("--date", type=float, default=None, help="level model: decimal year for the world magnetic model")
    e.add_argument("--strength", type=float, default=None,
                   help="expected field strength, uT (default: from the log's metadata, else the fitted radius)")
    e.add_argument("--no-robust", action="store_true", help="keep outliers (no MAD rejection)")
    e.set_defaults(func=_cmd_ellipsoid)

    v = sub.add_parser("vector", help="attitude-aided hard/soft-iron fit m = S C_n^b m_n + b")
    common(v)
    v.add_argument("--attitude", choices=["ref", "ekf", "gps"], default="ref",
                   help="attitude source: the log's reference attitude; the EKF without magnetometer (a car: GPS "
                   "course as heading); or GPS course + levelled tilt at the fixes (default ref)")
    v.add_argument("--min-speed", type=float, default=5.0, help="with --attitude gps: speed threshold, m/s")
    v.add_argument("--field-ned", type=_field, default=None, metavar="N,E,D",
                   help="expected Earth field, uT NED (default: log metadata, else the WMM with --date)")
    v.add_argument("--date", type=float, default=None, help="decimal year for the world magnetic model")
    v.add_argument("--model", choices=["general", "level"], default="general",
                   help="general: any S (12 unknowns, needs tilt); level: symmetric S with S_zz = 1 and b_z the "
                   "effective vertical offset b_z + (S_zz - 1) m_D, the part a car determines (default general)")
    v.set_defaults(func=_cmd_vector)
