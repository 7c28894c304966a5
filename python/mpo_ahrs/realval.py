"""Validation on real recordings: our estimators against the onboard estimate or ground truth
that a log carries as its ``ref`` stream (``mpo-ahrs compare LOG``).

The agreement figure is the RMS of the roll, pitch and yaw differences (estimate minus
reference, degrees, wrapped to (−180, 180]) at the reference's timestamps, over a scoring
window: from 10 s after the start of the log on, or, where the reader marks the airborne part of
a flight (``meta["airborne_span_s"]``), that part only. The bounds of issue 6 are 2° RMS for roll
and pitch and 5° for yaw.

Settings are the same for every log: the estimators' defaults plus what the log's metadata says
(``mpo_ahrs.estimate.vehicle_settings``: vehicle kind, declination from the onboard filter's
parameters), and one rule for a magnetometer the reader flags as uncalibrated
(``meta["mag_calibrated"] is False``): it is not used, as an onboard GPS/INS does not use it
(``magnetometer_rule``). Nothing is tuned per log.

``reference_checks`` gives evidence on the reference itself, independent of our estimators: its
roll/pitch against the accelerometer's tilt at rest, and, for an aircraft with an airspeed-free
wind model, its heading against the GPS track on straight runs.
"""

from __future__ import annotations

import argparse
import json
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np

from .evaluate import ANGLES, AttitudeErrors, attitude_errors
from .figures import save_figure
from .log import LogError, SensorLog
from .rotations import quat_to_euler, tilt_from_accel, wrap_pi

__all__ = [
    "BOUNDS_DEG", "SKIP_S", "Agreement", "Comparison", "magnetometer_rule", "scoring_window",
    "compare_log", "reference_checks", "plot_comparison", "format_agreement", "file_stem", "register_cli",
]

#: Issue 6 acceptance: RMS difference bounds per angle, degrees.
BOUNDS_DEG: dict[str, float] = {"roll": 2.0, "pitch": 2.0, "yaw": 5.0}
#: Scoring starts this long after the log's first IMU sample (convergence), s.
SKIP_S = 10.0
#: Standard gravity, m/s^2 (the still-window test of ``reference_checks``).
_G = 9.80665


@dataclass
class Agreement:
    """One estimator against the reference over the scoring window: RMS and maximum absolute
    differences (degrees) per angle, the number of reference samples scored, and the full
    difference series (``errors``, at the reference times the estimate covers)."""

    estimator: str
    rms_deg: dict[str, float]
    max_abs_deg: dict[str, float]
    samples: int
    errors: AttitudeErrors
    t_est: np.ndarray
    euler_est: np.ndarray  # (n, 3) rad, at t_est
    flag_counts: dict[str, int]

    def within_bounds(self) -> dict[str, bool]:
        return {a: self.rms_deg[a] <= BOUNDS_DEG[a] for a in ANGLES}

    def summary(self) -> dict[str, Any]:
        return {
            "rms_deg": self.rms_deg,
            "max_abs_deg": self.max_abs_deg,
            "samples": self.samples,
            "within_bounds": self.within_bounds(),
            "flag_counts": {k: v for k, v in self.flag_counts.items() if v},
        }


@dataclass
class Comparison:
    """Every estimator's agreement with one log's reference."""

    source: str
    reference: str
    window_s: tuple[float, float]
    magnetometer: str
    settings: dict[str, Any]
    agreements: dict[str, Agreement] = field(default_factory=dict)
    t_ref: np.ndarray = field(default_factory=lambda: np.empty(0))
    euler_ref: np.ndarray = field(default_factory=lambda: np.empty((0, 3)))
    #: Log time of the first IMU sample, s: reports and plots count seconds from it.
    start_s: float = 0.0

    def window_from_start(self) -> tuple[float, float]:
        """The scoring window in seconds from the start of the log."""
        return self.window_s[0] - self.start_s, self.window_s[1] - self.start_s

    def summary(self) -> dict[str, Any]:
        return {
            "source": self.source,
            "reference": self.reference,
            "window_s": list(self.window_from_start()),
            "log_start_s": self.start_s,
            "magnetometer": self.magnetometer,
            "settings": self.settings,
            "bounds_deg": BOUNDS_DEG,
            "estimators": {k: a.summary() for k, a in self.agreements.items()},
        }


def magnetometer_rule(log: SensorLog, mag_cal: Any = None) -> tuple[Any, dict[str, Any], str]:
    """The magnetometer handling for a log, the same rule for every log: ``(mag_cal, settings,
    description)``. A calibration given (``mag_cal``: a calibration object or the path of its
    JSON artefact) is applied. Otherwise a magnetometer the reader flags as uncalibrated is not
    used, as an onboard GPS/INS does not use it (``mpo_ahrs.estimate.vehicle_settings`` applies
    the same rule): the heading then starts from the GPS course and the GPS acceleration refines
    it; any other is used as logged, and the description says what is known of it."""
    if "mag" not in log or len(log["mag"]) == 0:
        return None, {}, "none in the log"
    if mag_cal is not None:
        from .magcal import load_calibration

        name = Path(mag_cal).name if isinstance(mag_cal, (str, Path)) else "the calibration given"
        cal = load_calibration(mag_cal) if isinstance(mag_cal, (str, Path)) else mag_cal
        return cal, {}, f"calibrated here: {cal.kind} calibration from {name}"
    meta = log.meta
    if meta.get("mag_calibrated") is False:
        return None, {"use_mag": False}, "flagged uncalibrated by the reader: not used (GPS/INS heading)"
    if meta.get("mag_calibrated") is True:
        return None, {}, "as logged, calibrated by the logger (the reader says so)"
    if "distortion" in meta and str(meta.get("source", "")).startswith("sim:"):
        what = "with hard- and soft-iron distortion" if meta["distortion"] else "without distortion"
        return None, {}, f"as logged: simulated {what}, no calibration applied"
    return None, {}, "as logged, no calibration applied (the log does not say whether the logger calibrated it)"


def scoring_window(log: SensorLog, skip_s: float = SKIP_S) -> tuple[float, float]:
    """``(t0, t1)`` in log time, s: the airborne part when the reader marks one, else from
    ``skip_s`` after the first IMU sample to the end."""
    if "imu" not in log or len(log["imu"]) < 2:
        raise LogError(f"{log.meta.get('source', 'the log')}: no IMU samples to estimate from")
    t = log.t_imu
    span = log.meta.get("airborne_span_s")
    if span:
        return max(float(span[0]), t[0] + skip_s), float(span[1])
    return float(t[0] + skip_s), float(t[-1])


def compare_log(
    log: SensorLog,
    estimators: Sequence[str] = ("ekf", "mpo"),
    settings: Mapping[str, Any] | None = None,
    skip_s: float = SKIP_S,
    mag_cal: Any = None,
    source: str | None = None,
) -> Comparison:
    """Run each estimator over the log and score it against the log's reference over
    ``scoring_window``. ``settings`` (SI units) are added to every estimator's, for
    experiments; the validation itself passes none. ``mag_cal``: a magnetometer calibration to
    apply (see ``magnetometer_rule``). ``source``: the log's file, for the report (default the
    log's ``meta["source"]``)."""
    from .estimate import estimate

    src = source or str(log.meta.get("source", "<memory>"))
    if "ref" not in log or len(log["ref"]) == 0:
        raise LogError(f"{src}: no reference attitude (onboard estimate or ground truth) to compare with")
    t0, t1 = scoring_window(log, skip_s)
    if t1 <= t0:
        raise LogError(f"{src}: the log ends before the scoring window starts ({skip_s} s after its start)")
    cal, mag_settings, mag_note = magnetometer_rule(log, mag_cal)
    extra = {**mag_settings, **(settings or {})}
    ref = log["ref"]
    comp = Comparison(src, str(log.meta.get("reference", "unknown")), (t0, t1), mag_note, extra,
                      t_ref=ref.t, euler_ref=np.column_stack(quat_to_euler(ref.data)), start_s=float(log.t_imu[0]))
    for name in estimators:
        _, res = estimate(log, name, extra, mag_cal=cal)
        err = attitude_errors(res.t, res.quat, ref.t, ref.data)
        keep = (err.t >= t0) & (err.t <= t1)
        if not np.any(keep):
            raise LogError(f"{src}: no reference sample inside the scoring window {t0:.1f}-{t1:.1f} s")
        d = {a: err.angle(a)[keep] for a in ANGLES}
        comp.agreements[name] = Agreement(
            name,
            {a: float(np.sqrt(np.mean(d[a] ** 2))) for a in ANGLES},
            {a: float(np.max(np.abs(d[a]))) for a in ANGLES},
            int(np.count_nonzero(keep)),
            err,
            res.t,
            res.euler,
            res.flag_counts(),
        )
    return comp


def _still_windows(log: SensorLog, window_s: float = 1.0) -> np.ndarray:
    """IMU indices at the centre of ``window_s`` windows with a low rate and ``|f| ≈ g``."""
    t = log.t_imu
    quiet = (np.linalg.norm(log.gyro, axis=1) < 0.05) & (np.abs(np.linalg.norm(log.accel, axis=1) - _G) < 0.3)
    n = max(1, int(window_s / np.median(np.diff(t))))
    still = np.convolve(quiet.astype(int), np.ones(n, int), "valid") == n
    return np.flatnonzero(still) + n // 2


def reference_checks(log: SensorLog) -> dict[str, Any]:
    """Evidence on the reference, independent of our estimators (degrees):

    * ``tilt_at_rest``: the reference roll/pitch minus the accelerometer's tilt in still
      windows (mean and RMS), where the accelerometer measures gravity alone;
    * ``heading_vs_track`` (logs with GPS and a moving vehicle): on straight, level runs
      (|roll| < 5°, |yaw rate| < 0.05 rad/s, ground speed > 5 m/s) the GPS velocity minus a
      constant wind (fitted, airspeed-free: the air-relative velocity must point along the
      heading; zero wind for a car) is the track; the mean and spread of track minus reference
      heading say how far the reference heading is off (sideslip and gusts add to the spread).
      ``course_minus_heading_std`` is the same without the wind, for comparison.
    """
    out: dict[str, Any] = {}
    ref = log["ref"]
    idx = _still_windows(log)
    idx = idx[(log.t_imu[idx] >= ref.t[0]) & (log.t_imu[idx] <= ref.t[-1])]
    if len(idx):
        j = np.clip(np.searchsorted(ref.t, log.t_imu[idx]), 0, len(ref) - 1)
        roll, pitch, _ = quat_to_euler(ref.data[j])
        a_roll, a_pitch = tilt_from_accel(log.accel[idx])
        dr, dp = np.degrees(wrap_pi(roll - a_roll)), np.degrees(pitch - a_pitch)
        out["tilt_at_rest"] = {
            "samples": int(len(idx)),
            "roll_mean": float(dr.mean()), "roll_rms": float(np.sqrt(np.mean(dr ** 2))),
            "pitch_mean": float(dp.mean()), "pitch_rms": float(np.sqrt(np.mean(dp ** 2))),
        }
    if "gps" in log and len(log["gps"]) > 10:
        out.update(_heading_vs_track(log))
    return out


def _heading_vs_track(log: SensorLog) -> dict[str, Any]:
    gps, ref = log["gps"], log["ref"]
    inside = (gps.t >= ref.t[0]) & (gps.t <= ref.t[-1])
    t = gps.t[inside]
    v = np.c_[gps.column("vel_n"), gps.column("vel_e")][inside]
    j = np.clip(np.searchsorted(ref.t, t), 0, len(ref) - 1)
    roll, _, yaw = quat_to_euler(ref.data[j])
    k = np.clip(np.searchsorted(log.t_imu, t), 0, len(log.t_imu) - 1)
    straight = (np.abs(roll) < np.radians(5)) & (np.abs(log.gyro[k, 2]) < 0.05) & (np.hypot(*v.T) > 5.0)
    if np.count_nonzero(straight) < 10:
        return {}
    v, yaw = v[straight], yaw[straight]
    wind = log.meta.get("vehicle") != "car"
    # Gauss-Newton on the cross-track residual n(ψ+δ)·(v − w) = 0: airspeed-free, one equation
    # per fix, unknowns δ and (for an aircraft) the wind w.
    x = np.zeros(3)
    for _ in range(20):
        psi = yaw + x[0]
        u, n = np.c_[np.cos(psi), np.sin(psi)], np.c_[-np.sin(psi), np.cos(psi)]
        rel = v - x[1:]
        r = np.einsum("ij,ij->i", n, rel)
        jac = np.c_[-np.einsum("ij,ij->i", u, rel), -n] if wind else -np.einsum("ij,ij->i", u, rel)[:, None]
        step, *_ = np.linalg.lstsq(jac, -r, rcond=None)
        x[: len(step)] += step
        if np.max(np.abs(step)) < 1e-9:
            break
    rel = v - x[1:]
    d = np.degrees(wrap_pi(np.arctan2(rel[:, 1], rel[:, 0]) - yaw))
    course = np.degrees(wrap_pi(np.arctan2(v[:, 1], v[:, 0]) - yaw))
    return {"heading_vs_track": {
        "fixes": int(len(yaw)),
        "wind_n_mps": float(x[1]), "wind_e_mps": float(x[2]),
        "track_minus_heading_mean": float(d.mean()),
        "track_minus_heading_std": float(d.std()),
        "course_minus_heading_std": float(course.std()),
    }}


def format_agreement(comps: Sequence[Comparison]) -> str:
    """A Markdown table: one row per (log, estimator), RMS roll/pitch/yaw difference (deg), a
    mark where the bound is exceeded."""
    lines = ["| log | reference | window (s) | estimator | roll RMS | pitch RMS | yaw RMS |",
             "|---|---|---|---|---|---|---|"]
    for c in comps:
        for name, a in c.agreements.items():
            ok = a.within_bounds()
            cells = " | ".join(f"{a.rms_deg[x]:.2f}" + ("" if ok[x] else " ✗") for x in ANGLES)
            w0, w1 = c.window_from_start()
            lines.append(f"| {Path(c.source).name} | {c.reference} | {w0:.1f}-{w1:.1f} | "
                         f"{name.upper()} | {cells} |")
    return "\n".join(lines)


def plot_comparison(comp: Comparison, out_dir: str | Path, stem: str | None = None) -> list[Path]:
    """Two PNGs in ``out_dir``: ``STEM_angles.png`` (reference and every estimate, roll/pitch/yaw
    over time) and ``STEM_diff.png`` (estimate minus reference), the scoring window shaded; time in
    seconds from the start of the log. ``stem`` defaults to the log's file name without its
    suffix, characters other than letters, digits, ``.``, ``-`` and ``_`` replaced by ``_``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    stem = file_stem(stem or Path(comp.source).stem)
    t0, t1 = comp.window_from_start()
    z = comp.start_s
    paths = []

    fig, axes = plt.subplots(3, 1, figsize=(11, 8), sharex=True)
    for i, (ax, name) in enumerate(zip(axes, ANGLES)):
        ax.plot(comp.t_ref - z, np.degrees(comp.euler_ref[:, i]), "k", lw=1.2, label=f"reference ({comp.reference})")
        for est, a in comp.agreements.items():
            ax.plot(a.t_est - z, np.degrees(a.euler_est[:, i]), lw=0.8, label=est.upper())
        ax.axvspan(t0, t1, color="0.9", zorder=0)
        ax.set_ylabel(f"{name} (deg)")
    axes[0].legend(loc="upper right", fontsize=8)
    axes[0].set_title(f"{Path(comp.source).name}: attitude (scoring window shaded)")
    axes[-1].set_xlabel("time from the start of the log (s)")
    paths.append(save_figure(fig, out / f"{stem}_angles.png"))

    fig, axes = plt.subplots(3, 1, figsize=(11, 8), sharex=True)
    for ax, name in zip(axes, ANGLES):
        for est, a in comp.agreements.items():
            ax.plot(a.errors.t - z, a.errors.angle(name), lw=0.8, label=f"{est.upper()} (RMS {a.rms_deg[name]:.2f}°)")
        ax.axvspan(t0, t1, color="0.9", zorder=0)
        for b in (-BOUNDS_DEG[name], BOUNDS_DEG[name]):
            ax.axhline(b, color="r", ls=":", lw=0.8)
        ax.set_ylabel(f"Δ{name} (deg)")
        ax.legend(loc="upper right", fontsize=8)
    axes[0].set_title(f"{Path(comp.source).name}: estimate minus reference (bounds dotted)")
    axes[-1].set_xlabel("time from the start of the log (s)")
    paths.append(save_figure(fig, out / f"{stem}_diff.png"))
    return paths


def file_stem(text: str) -> str:
    """``text`` usable as a file name on every system: characters other than letters, digits,
    ``.``, ``-`` and ``_`` become ``_``."""
    return re.sub(r"[^A-Za-z0-9._-]", "_", text)


def _domain_notes(comp: Comparison, log: SensorLog, settings: Mapping[str, Any], skip_s: float,
                  chosen: bool, mag_cal: Any = None) -> list[str]:
    """The Euler filters that left their pitch domain (``domain.advice``): each one's message, and
    its all-attitude counterpart's agreement added to ``comp`` where the advice runs it."""
    from .domain import advice, check_pitch

    notes = []
    for name, ag in list(comp.agreements.items()):
        check = check_pitch(name, ag.t_est, ag.euler_est[:, 1], ag.flag_counts.get("PITCH_SATURATED", 0))
        use, message = advice(check, log.meta, chosen, beside=True)
        if message:
            notes.append(message)
        if use and use not in comp.agreements:
            comp.agreements[use] = compare_log(log, [use], settings, skip_s, mag_cal=mag_cal).agreements[use]
    return notes


def _cmd_compare(a: argparse.Namespace) -> int:
    from .cli import _parse_settings, gap_settings
    from .io import read_log

    log = read_log(a.log, max_gap_s=a.max_gap)
    settings = {**gap_settings(a), **_parse_settings(a.set)}
    comp = compare_log(log, a.estimator or ("ekf", "mpo"), settings, skip_s=a.skip, mag_cal=a.mag_cal, source=a.log)
    notes = _domain_notes(comp, log, settings, a.skip, chosen=a.estimator is not None, mag_cal=a.mag_cal)
    checks = reference_checks(log)
    plots = [str(p) for p in plot_comparison(comp, a.plots)] if a.plots else []
    if a.json:
        print(json.dumps({**comp.summary(), "notes": notes, "reference_checks": checks, "plots": plots}, indent=2))
    else:
        for n in notes:
            print(n)
        w0, w1 = comp.window_from_start()
        print(f"{comp.source}: reference {comp.reference}, scored {w0:.1f}-{w1:.1f} s from the start; "
              f"magnetometer {comp.magnetometer}")
        print(format_agreement([comp]))
        print("RMS difference in degrees; ✗ beyond the bounds "
              + ", ".join(f"{k} {v:g}°" for k, v in BOUNDS_DEG.items()))
        for name, v in checks.items():
            print(f"reference check {name}: " + ", ".join(
                f"{k} {x:.2f}" if isinstance(x, float) else f"{k} {x}" for k, x in v.items()))
        for p in plots:
            print(f"wrote {p}")
    return 0


def register_cli(subparsers: Any) -> None:
    """Add ``mpo-ahrs compare LOG [--estimator ekf mpo eskf esmpo] [--plots DIR] [--json]``."""
    c = subparsers.add_parser(
        "compare", help="run the estimators (EKF and MPO by default) on a real log and compare with its onboard estimate or ground truth",
        description="Validation on a real recording: run the estimators with the same settings as for every log "
        "(the log's vehicle kind and declination; a magnetometer the reader flags as uncalibrated is not used, "
        "the GPS then gives the heading) and report the RMS roll/pitch/yaw difference (deg) from the log's "
        f"reference, from {SKIP_S:g} s after the start, or over the airborne part of a flight where the reader "
        "marks it. Bounds: roll and pitch 2°, yaw 5°. Also prints reference checks independent of our "
        "estimators (tilt at rest against the accelerometer, heading against the GPS track on straight runs).")
    c.add_argument("log", help="a log with a reference attitude (PX4 ULog, UMN Thor MAT, our .h5/.csv, ...)")
    from .estimate import ESTIMATORS

    c.add_argument("--estimator", nargs="+", default=None, choices=list(ESTIMATORS),
                   help="estimators to run (default: ekf mpo, and beside each its all-attitude counterpart eskf or "
                   "esmpo when the log's vehicle is unknown or hand-held and its pitch goes beyond ±80°, said in the "
                   "output; estimators chosen here are run as they are, with a recommendation)")
    c.add_argument("--skip", type=float, default=SKIP_S, help=f"seconds ignored after the start (default {SKIP_S:g})")
    c.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="extra estimator setting in SI units for experiments (the validation uses none)")
    from .cli import add_gap_options

    add_gap_options(c)
    c.add_argument("--plots", metavar="DIR", default=None,
                   help="write LOG_angles.png (estimates and reference) and LOG_diff.png (differences) into DIR")
    c.add_argument("--mag-cal", metavar="FILE", default=None,
                   help="magnetometer calibration JSON from `mpo-ahrs calibrate` to apply (harmonic: corrects the "
                   "heading; ellipsoid or vector: corrects the field)")
    c.add_argument("--json", action="store_true", help="print JSON instead of the table")
    c.set_defaults(func=_cmd_compare)
