"""Running the estimators on sensor logs, in memory or streamed in chunks from a file.

The estimators live in the Rust core (``mpo_ahrs._core``); this module chooses settings from
the log's metadata (vehicle kind, declination), feeds the streams and returns the estimate as an
``est`` stream (body-to-NED quaternion and gyroscope bias) next to the log's reference.
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any

import numpy as np

from . import _core
from .estimators import Ekf, Eskf, Esmpo, Estimator, Mpo
from .log import LogError, SensorLog

__all__ = ["ESTIMATORS", "make_estimator", "vehicle_settings", "calibration_settings", "run_settings", "site_declination",
           "DeclinationWarning", "estimate", "estimate_file", "EstimateResult"]

#: Estimator names and their classes (:mod:`mpo_ahrs.estimators`). Each takes keyword settings (SI units).
ESTIMATORS: dict[str, type[Estimator]] = {c.name: c for c in (Ekf, Mpo, Eskf, Esmpo)}


#: The MPO's heading weight (``heading_noise``, rad·√s) on an aircraft whose magnetometer is corrected by a harmonic
#: (heading-only) calibration: the core's aircraft preset (``mpo_ahrs._core.vehicle_preset``),
#: which says why. With a field calibration or an undistorted magnetometer the default weight stays.
MPO_HARMONIC_FLIGHT_HEADING_NOISE = _core.vehicle_preset("aircraft", "mpo", True)["heading_noise"]


def _preset(meta: Mapping[str, Any], estimator: str, harmonic: bool = False) -> dict[str, Any]:
    """The core's preset for the log's vehicle; a vehicle it has no preset for is refused."""
    vehicle = meta.get("vehicle", "unknown")
    try:
        return _core.vehicle_preset(vehicle, estimator, harmonic)
    except ValueError as e:
        raise LogError(f"{meta.get('source', 'the log')}: {e}") from None


def vehicle_settings(meta: Mapping[str, Any], estimator: str = "ekf") -> dict[str, Any]:
    """Settings that follow from what the log says about the vehicle.

    * the core's vehicle preset (``mpo_ahrs._core.vehicle_preset``, docs/vehicles.md; a log's
      "flight" is the aircraft): a car's GPS course is its heading and its body velocity forward,
      an aircraft's course is its track and its tilt comes from the GPS acceleration while GPS is
      fresh, the MPO's ``q_scale`` per vehicle, the error-state filters' hand-held settings for a
      hand-held or unknown vehicle; a log's ``gps_course_is_heading`` overrides the preset's. A
      vehicle the core has no preset for is refused (``LogError``, naming the valid ones);
    * a magnetometer the reader flags as uncalibrated (``mag_calibrated`` false) is not used;
    * the declination (degrees east in ``meta["declination_deg"]``) turns magnetic heading
      into true heading;
    * the Earth field of the site (``meta["earth_field_ned_uT"]``, the simulator's) gives the
      norm and dip a hard iron learned in flight must leave (``expected_field_norm``, ``_dip``);
    * a position-only receiver (``meta["gps_position_only"]``, set by the readers and the
      simulator) has its velocity derived from the positions inside the core
      (``gps_velocity_from_positions``), and a known GPS latency (``meta["gps_latency_s"]``) is
      handled by comparing each fix with the estimate at its time of validity (``gps_latency``).
    """
    s: dict[str, Any] = _preset(meta, estimator)
    s["gps_course_is_heading"] = bool(meta.get("gps_course_is_heading", s["gps_course_is_heading"]))
    if meta.get("declination_deg") is not None:
        s["declination"] = math.radians(float(meta["declination_deg"]))
    if meta.get("mag_calibrated") is False:
        # A reader that found the magnetometer uncalibrated (UMN Thor): heading then comes from
        # GPS, as in the onboard GPS/INS, unless the user passes a calibration.
        s["use_mag"] = False
    if meta.get("earth_field_ned_uT") is not None:
        # The field a learned hard iron must leave (norm and dip), where the log knows it.
        n, e, d = (float(v) for v in meta["earth_field_ned_uT"])
        s["expected_field_norm"], s["expected_field_dip"] = math.sqrt(n * n + e * e + d * d), math.atan2(d, math.hypot(n, e))
    if meta.get("gps_position_only"):
        s["gps_velocity_from_positions"] = True
    if float(meta.get("gps_latency_s") or 0.0) > 0.0:
        s["gps_latency"] = float(meta["gps_latency_s"])
    return s


#: The online field-norm / dip gate (the core's ``MagMonitor``) turned on with a field
#: calibration (ellipsoid or vector), whose corrected field has a constant norm to a fraction of a
#: percent: a sample is not used when the NED field, low-passed over ``mag_lp_tau`` (s), departs
#: from the learned reference by more than ``mag_norm_tol`` (relative) in norm or ``mag_dip_tol``
#: (rad) in dip, nor for ``mag_undisturbed_time`` (s) after. A switched electrical load of 3-8 uT
#: changes a 48 uT field by 1-15 %; the low-pass makes the per-sample noise (0.3 %) negligible.
#: Tuned on flight seeds 0-7 and car seeds 0-3 (bench/studies/calibrated_accuracy.py reports 1000+).
FIELD_GATE: dict[str, Any] = {"mag_rejection": True, "mag_norm_tol": 0.005, "mag_dip_tol": 0.02,
                              "mag_lp_tau": 0.5, "mag_undisturbed_time": 5.0}


def calibration_settings(cal: Any, estimator: str = "ekf", meta: Mapping[str, Any] | None = None, *,
                         gps: bool = False) -> dict[str, Any]:
    """Estimator settings that apply a magnetometer calibration inside the core: the harmonic
    (swinging) model corrects the heading, and on an aircraft (``meta``) the MPO weighs it less
    (``MPO_HARMONIC_FLIGHT_HEADING_NOISE``); an ellipsoid calibration corrects the field vector
    instead (see ``apply_calibration``).

    With a field calibration the Euler filters ("ekf", "mpo") also gate the field (``FIELD_GATE``),
    but only when the log has GPS (``gps``): the gate judges the field's norm and dip in the
    estimated NED frame, and the dip is only as good as the estimated vertical, which GPS-aided
    levelling keeps within a fraction of a degree; without GPS a vehicle's accelerations tilt it
    by more than the gate's tolerance, and the gate would reject the calibrated field it is
    there to protect (it rejected 84 % of a GPS-less car drive's samples). The error-state
    filters keep their own disturbance settings."""
    from .magcal import HarmonicCalibration

    if cal is None:
        return {}
    # A calibrated magnetometer is used even where the log flags the raw one as uncalibrated.
    if isinstance(cal, HarmonicCalibration):
        out: dict[str, Any] = {"use_mag": True, "heading_correction": [float(c) for c in cal.coefficients]}
        heading_noise = _preset(meta or {}, estimator, harmonic=True).get("heading_noise")
        if heading_noise is not None:
            out["heading_noise"] = heading_noise
        return out
    return {"use_mag": True, **(FIELD_GATE if gps and estimator in ("ekf", "mpo") else {})}


def apply_calibration(log: SensorLog, cal: Any) -> SensorLog:
    """The log with an ellipsoid calibration applied to its magnetometer stream, or a centred
    harmonic calibration's offset removed from it (a copy; otherwise the log as it is)."""
    from .magcal import EllipsoidCalibration, HarmonicCalibration

    if "mag" not in log:
        return log
    if isinstance(cal, EllipsoidCalibration):
        data = cal.apply(log["mag"].data)
    elif isinstance(cal, HarmonicCalibration) and np.any(cal.offset != 0.0):
        data = log["mag"].data - cal.offset
    else:
        return log
    out = SensorLog(dict(log.streams), dict(log.meta))
    out.add("mag", log["mag"].t, data)
    return out


def make_estimator(name: str, meta: Mapping[str, Any] | None = None, settings: Mapping[str, Any] | None = None,
                   *, check_units: bool = True) -> Estimator:
    """An estimator (``Ekf``, ``Mpo``, ``Eskf`` or ``Esmpo``) ready for ``process`` chunks or
    streaming, with the settings of ``vehicle_settings(meta)``; explicit ``settings`` override
    them. ``check_units`` as in :class:`mpo_ahrs.estimators.Estimator`."""
    try:
        cls = ESTIMATORS[name]
    except KeyError:
        raise LogError(f"unknown estimator {name!r}; choose one of: {', '.join(ESTIMATORS)}") from None
    s = vehicle_settings(meta or {}, name)
    s.update(settings or {})
    try:
        return cls(check_units=check_units, **s)
    except ValueError as e:
        raise LogError(f"invalid settings for {name}: {e}") from None


class EstimateResult:
    """The output of an estimator over a log, one row per IMU sample.

    Attributes:
        t: (n,) IMU timestamps, s.
        quat: (n, 4) attitude, body-to-NED quaternion, scalar first.
        euler: (n, 3) roll, pitch, yaw, rad.
        gyro_bias: (n, 3) gyroscope bias estimate, rad/s.
        sigma: (n, 3) one-sigma of roll, pitch and yaw, rad.
        flags: (n,) uint32 status flags, bits of ``FLAGS``.
        calibration: After a whole run, the estimator's ``calibration()`` at its end (the
            magnetometer's verdict against the course and its online calibration), else None.
    """

    def __init__(self, t: np.ndarray, out: Mapping[str, np.ndarray], calibration: dict[str, Any] | None = None):
        self.t = t
        self.calibration = calibration
        self.quat = out["quat"]
        self.euler = out["euler"]
        self.gyro_bias = out["gyro_bias"]
        self.sigma = out["sigma"]
        self.flags = out["flags"]

    def flag_counts(self) -> dict[str, int]:
        """The number of rows on which each status flag is set, by flag name."""
        return {name: int(np.count_nonzero(self.flags & bit)) for name, bit in _core.FLAGS.items()}


def _feed(est, log: SensorLog, smooth: bool = False) -> dict[str, np.ndarray]:
    """``est.process`` over the log's streams, or with ``smooth`` ``est.smooth`` (the ESKF's)."""
    imu = log["imu"]
    kw: dict[str, np.ndarray] = {}
    if "mag" in log and len(log["mag"]):
        kw["t_mag"], kw["mag"] = log["mag"].t, log["mag"].data
    if "gps" in log and len(log["gps"]):
        kw["t_gps"], kw["gps"] = log["gps"].t, log["gps"].data
    try:
        return (est.smooth if smooth else est.process)(imu.t, imu.data, **kw)
    except ValueError as e:
        raise LogError(f"{log.meta.get('source', '<memory>')}: {e}") from None


def estimate(
    log: SensorLog,
    estimator: str = "ekf",
    settings: Mapping[str, Any] | None = None,
    mag_cal: Any = None,
    smooth: bool = False,
) -> tuple[SensorLog, EstimateResult]:
    """Estimate the attitude over a whole in-memory log.

    The settings applied are, in order: the preset of the vehicle the log's metadata names, the
    calibration's, the declination (the log's, else the world model at its GPS position), then
    ``settings``.

    Args:
        log: The log, e.g. from ``read_log`` or ``simulate``.
        estimator: "ekf", "mpo", "eskf" or "esmpo".
        settings: Estimator settings (SI units) over the vehicle's preset.
        mag_cal: A magnetometer calibration (from ``calibrate_harmonic``, ``calibrate_ellipsoid``,
            ``calibrate_vector`` or ``load_calibration``), or the path of its JSON file.
        smooth: The ESKF's Rauch-Tung-Striebel smoother instead of the filter (non-causal; see
            ``Eskf.smooth``), for ``estimator`` "eskf" only.

    Returns:
        A new log with the streams ``est`` (quaternion and gyroscope bias) and ``att`` (Euler
        angles, sigma and flags), one row per IMU sample, and the input's ``ref`` if it has one;
        and the same estimate as arrays.

    Raises:
        LogError: An unknown estimator, invalid settings, input the estimator refuses, or
            ``smooth`` with another estimator than the ESKF.

    Warns:
        DeclinationWarning: The magnetometer gives the heading and the declination is unknown
            (no GPS and none in the log): headings are then magnetic.
    """
    if smooth and estimator != "eskf":
        raise LogError(f"smoothing is done with the eskf, not the {estimator}")
    cal = _load_cal(mag_cal)
    log = apply_calibration(log, cal)
    extra, meta = run_settings(log, estimator, settings, cal)
    est = make_estimator(estimator, meta, extra)
    res = EstimateResult(log.t_imu, _feed(est, log, smooth))
    res.calibration = est.calibration()
    meta = _result_meta(meta, estimator, est.settings())
    if smooth:
        meta["smoothed"] = True
    out = _result_log(log, res, meta)
    return out, res


class DeclinationWarning(UserWarning):
    """The declination is unknown where the heading comes from the magnetometer: headings are
    then magnetic, not true."""


def site_declination(log: SensorLog, date: Any = None) -> tuple[float | None, str]:
    """The declination (degrees east) for a log and where it comes from: the log's
    ``meta["declination_deg"]``; else the world magnetic model at the log's median GPS position
    on ``date`` (else ``meta["date"]``, else today: the declination changes by a few tenths of a
    degree per year); else ``None`` (no GPS)."""
    if log.meta.get("declination_deg") is not None:
        return float(log.meta["declination_deg"]), str(log.meta.get("declination_source", "the log's metadata"))
    if "gps" not in log or len(log["gps"]) == 0:
        return None, "unknown (no GPS position and no declination in the log)"
    field, source = _site_field(log, date)
    return field.declination_deg, source


def _site_field(log: SensorLog, date: Any = None) -> tuple[Any, str]:
    """The world magnetic model's field at the log's median GPS position on ``date`` (else
    ``meta["date"]``, else today) and a description of where it comes from."""
    import datetime

    from .geomag import decimal_year, earth_field

    when = date if date is not None else log.meta.get("date")
    year = decimal_year(when if when is not None else datetime.date.today())
    lat, lon, alt = np.median(log["gps"].data[:, :3], axis=0)
    field = earth_field(float(lat), float(lon), float(alt), year, allow_extrapolation=True)
    dated = "" if when is not None else " (the log has no date: today's)"
    return field, f"world magnetic model at the median GPS position {lat:.4f}, {lon:.4f} deg, {year:.1f}{dated}"


def run_settings(log: SensorLog, estimator: str, settings: Mapping[str, Any] | None, cal: Any
                 ) -> tuple[dict[str, Any], dict[str, Any]]:
    """The settings that ``estimate`` adds to the vehicle's for this log (the calibration's, the
    declination, then the caller's ``settings``) and the log's metadata with the declination and
    its source. The field gate of a calibration only with GPS fixes (``calibration_settings``).
    Warns (``DeclinationWarning``) when the magnetometer gives the heading and the declination
    is unknown."""
    has_gps = "gps" in log and len(log["gps"]) > 0
    extra = {**calibration_settings(cal, estimator, log.meta, gps=has_gps), **(settings or {})}
    meta = dict(log.meta)
    uses_mag = "mag" in log and {**vehicle_settings(meta, estimator), **extra}.get("use_mag", True)
    if uses_mag and "declination" not in extra:
        dec, source = site_declination(log)
        if dec is None:
            warnings.warn(f"{meta.get('source', 'the log')}: the magnetic declination is {source}; headings are "
                          "magnetic (declination 0): give the log a declination (e.g. --set declination=RAD) for "
                          "true headings", DeclinationWarning, stacklevel=3)
        else:
            meta["declination_deg"], meta["declination_source"] = dec, source
        if meta.get("earth_field_ned_uT") is None and has_gps:
            # The field a hard iron learned in flight must leave (``vehicle_settings``).
            meta["earth_field_ned_uT"] = [float(v) for v in _site_field(log)[0].field_ned]
    return extra, meta



def _load_cal(mag_cal: Any) -> Any:
    if mag_cal is None or not isinstance(mag_cal, (str, Path)):
        return mag_cal
    from .magcal import load_calibration

    return load_calibration(mag_cal)


def _result_meta(meta: Mapping[str, Any], estimator: str, settings: Mapping[str, Any]) -> dict[str, Any]:
    out = dict(meta)
    out["estimator"] = estimator
    out["estimator_settings"] = {k: (list(v) if isinstance(v, (list, tuple)) else v) for k, v in settings.items()}
    return out


def _result_log(log: SensorLog, res: EstimateResult, meta: Mapping[str, Any]) -> SensorLog:
    """The estimate as streams: ``est`` (quaternion, gyro bias), ``att`` (Euler angles, sigma,
    flags) and the input's ``ref`` if it has one."""
    out = SensorLog(meta=dict(meta))
    out.add("est", res.t, np.hstack([res.quat, res.gyro_bias]))
    out.add("att", res.t, np.hstack([res.euler, res.sigma, res.flags[:, None]]))
    if "ref" in log:
        out.streams["ref"] = log["ref"]
    return out


def estimate_file(
    in_path: str | Path | None,
    out_path: str | Path,
    estimator: str = "ekf",
    settings: Mapping[str, Any] | None = None,
    chunk_samples: int = 1_000_000,
    progress: bool = False,
    mag_cal: Any = None,
    mapping: str | Path | None = None,
    max_gap_s: float | None = None,
    details: dict[str, Any] | None = None,
) -> dict[str, int]:
    """Stream a log file through an estimator chunk by chunk and write the estimate.

    Memory stays bounded by ``chunk_samples`` whatever the log's length; the result is identical
    to the in-memory ``estimate`` (the core processes the samples in the same order).

    Args:
        in_path: The log file (any format ``read_log`` reads); None when ``mapping`` names the
            files.
        out_path: The output file, CSV (``.csv``) or HDF5 (``.h5``).
        estimator: "ekf", "mpo", "eskf" or "esmpo".
        settings: Estimator settings, as in ``estimate``.
        chunk_samples: Samples read and processed at a time.
        progress: Show a progress bar.
        mag_cal: A calibration or the path of its JSON file, as in ``estimate``.
        mapping: A mapping file for users' CSV files, as in ``read_log``.
        max_gap_s: The largest gap between timestamps the reader accepts (default: the
            validator's rule).
        details: If given, receives ``samples`` (the rows written), ``vehicle`` (the log's)
            and ``calibration`` (the estimator's ``calibration()`` at the end).

    Returns:
        The number of samples on which each status flag was set, by flag name.

    Raises:
        LogError: Unreadable or invalid input, or invalid settings.
    """
    from .io import LogWriter, iter_log_chunks

    cal = _load_cal(mag_cal)
    chunks: Iterable[SensorLog] = iter_log_chunks(in_path, max_samples=chunk_samples, mapping=mapping,
                                                  max_gap_s=max_gap_s)
    name = Path(in_path if in_path is not None else mapping or "").name
    counts: dict[str, int] = {name: 0 for name in _core.FLAGS}
    samples = 0
    writer = None
    est = None
    bar = None
    try:
        for chunk in chunks:
            if est is None:
                extra, meta = run_settings(chunk, estimator, settings, cal)
                # The reader has validated the chunks already.
                est = make_estimator(estimator, meta, extra, check_units=False)
                meta = _result_meta(meta, estimator, est.settings())
                kinds = ["est", "att"] + (["ref"] if "ref" in chunk else [])
                writer = LogWriter(out_path, kinds, meta)
                if progress:
                    from tqdm import tqdm

                    bar = tqdm(desc=f"estimate {name}", unit=" samples", unit_scale=True)
            chunk = apply_calibration(chunk, cal)
            if "imu" not in chunk:
                # A window without IMU samples still carries magnetometer/GPS data in order.
                chunk = SensorLog(dict(chunk.streams), chunk.meta)
                chunk.add("imu", np.empty(0), np.empty((0, 6)))
            res = EstimateResult(chunk["imu"].t, _feed(est, chunk))
            samples += len(res.t)
            for name, n in res.flag_counts().items():
                counts[name] += n
            writer.append(_result_log(chunk, res, {}))
            if bar is not None:
                bar.update(len(res.t))
    finally:
        if writer is not None:
            writer.close()
        if bar is not None:
            bar.close()
    if est is None:
        raise LogError(f"{name}: the log holds no samples")
    if details is not None:
        details.update(samples=samples, vehicle=meta.get("vehicle", "unknown"), calibration=est.calibration())
    return counts
