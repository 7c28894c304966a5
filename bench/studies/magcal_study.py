"""Acceptance study of issue 3: magnetometer calibration fitted on one drive, judged on another
drive of the same vehicle (the paper's calibration/evaluation split).

For vehicle v in [first, first + pairs): calibration drive seed 2v, evaluation drive seed 2v+1,
both ``simulate("car", seed, vehicle_seed=v)`` with the magnetic distortion on. On the
calibration drive: the harmonic fit against the GPS course (roll/pitch from the reference, and
from the levelled accelerometer), the paper's method and the centred one (the level vector
model's offset, GPS course + levelled tilt attitude, removed first), the attitude-independent
ellipsoid fit (refused on a car: it hardly tilts), its level model (no attitude, the world-model
field's horizontal and vertical strengths), and the attitude-aided vector fit, general and
level models (the true attitude; a reference INS; the magnetometer-free EKF attitude; GPS course
+ levelled tilt). On the evaluation drive: RMS
magnetic heading error, tilt-compensated with the TRUE roll and pitch, against the true heading
minus the declination, for each calibration. The road anomalies (5-15 uT for 2-5 s, a few per
drive) are outside any vehicle calibration: the headline figures exclude their intervals (from
the simulator's metadata), the "all samples" ones keep them.

Also: recovered hard iron |b_fit - b| / |b| and soft iron ||S_fit - S|| / ||S|| (Frobenius; and
relative to ||S - I||), and the harmonic residual against pitch with the part of it that the
tilt dependence of the distortion predicts (see ``tilt_term``).

    python bench/studies/magcal_study.py [--first 1000] [--pairs 20] [--duration S] [--plots DIR] [--json F]
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from typing import Any

import numpy as np

from mpo_ahrs.calibrate import (
    calibrate_ellipsoid,
    calibrate_harmonic,
    heading_errors,
    magnetic_heading,
    vector_data,
)
from mpo_ahrs.magcal import fit_vector
from mpo_ahrs.evaluate import calibration_recovery
from mpo_ahrs.log import LogError, SensorLog
from mpo_ahrs.rotations import euler_to_dcm, quat_to_dcm, quat_to_euler, wrap_pi
from mpo_ahrs.sim import simulate

DEG = math.pi / 180.0
PITCH_BINS_DEG = (0.0, 1.0, 2.0, 3.0, 6.0)


def clean_mask(log: SensorLog, t: np.ndarray) -> np.ndarray:
    """Samples outside the simulated road anomalies."""
    keep = np.ones(len(t), dtype=bool)
    for a, b in log.meta["mag_disturbance_intervals_s"]:
        keep &= ~((t >= a) & (t <= b))
    return keep


#: Date (decimal year) of the world magnetic model for the "ellipsoid_level_wmm" row.
WMM_DATE = 2025.0


def without_field(log: SensorLog) -> SensorLog:
    """The log without the simulator's expected field in its metadata (the world model is used)."""
    return SensorLog(dict(log.streams), {k: v for k, v in log.meta.items() if k != "earth_field_ned_uT"})


def rms_deg(e: np.ndarray) -> float:
    return float(np.degrees(np.sqrt(np.mean(np.square(e)))))


def tilt_term(log: SensorLog) -> np.ndarray:
    """Heading error (rad) that the vehicle's true distortion causes *because of the tilt*, noise
    free: the error at the actual attitude minus the error the same heading would have level.
    A heading-only model (the harmonic one is a function of heading) cannot represent it."""
    s, b = np.array(log.meta["soft_iron"]), np.array(log.meta["hard_iron_uT"])
    m_n = np.array(log.meta["earth_field_ned_uT"])
    roll, pitch, yaw = quat_to_euler(log["ref"].data)
    tilted = np.einsum("nji,j->ni", quat_to_dcm(log["ref"].data), m_n) @ s.T + b
    zero = np.zeros_like(yaw)
    level = np.einsum("nji,j->ni", euler_to_dcm(zero, zero, yaw), m_n) @ s.T + b
    return wrap_pi(magnetic_heading(level, zero, zero) - magnetic_heading(tilted, roll, pitch))


def truncation_term(log: SensorLog) -> np.ndarray:
    """Heading error (rad) of the level vehicle that no five-term model (8) can represent: the
    noise-free level error ``psi_true - psi_hat`` minus its least-squares fit in the regressors
    (10) of ``psi_hat``. A hard iron comparable to the horizontal field (r = |b_h| / H) makes the
    error ``atan(r sin / (1 + r cos))``-like, with harmonics of order k decaying only like r^k / k."""
    s, b = np.array(log.meta["soft_iron"]), np.array(log.meta["hard_iron_uT"])
    m_n = np.array(log.meta["earth_field_ned_uT"])
    yaw = quat_to_euler(log["ref"].data)[2]
    zero = np.zeros_like(yaw)
    psi_hat = magnetic_heading(np.einsum("nji,j->ni", euler_to_dcm(zero, zero, yaw), m_n) @ s.T + b, zero, zero)
    dec = math.radians(log.meta["declination_deg"])
    err = wrap_pi(yaw - dec - psi_hat)
    h = np.column_stack([np.ones_like(psi_hat), np.sin(psi_hat), np.cos(psi_hat),
                         np.sin(2 * psi_hat), np.cos(2 * psi_hat)])
    return err - h @ np.linalg.lstsq(h, err, rcond=None)[0]


def hard_iron_ratio(log: SensorLog) -> float:
    """r = |b_h| / H: the horizontal part of the vehicle's constant body-frame error field (the hard
    iron plus the soft iron acting on the vertical field, at level) over the horizontal field.
    The level heading error is atan(r sin / (1 + r cos))-like: its harmonics beyond the second
    grow like r^k / k, and for r >= 1 the measured heading no longer goes round the circle."""
    s, b = np.array(log.meta["soft_iron"]), np.array(log.meta["hard_iron_uT"])
    m_n = np.array(log.meta["earth_field_ned_uT"])
    b_eff = b + (s - np.eye(3))[:, 2] * m_n[2]
    return float(np.linalg.norm(b_eff[:2]) / np.linalg.norm(m_n[:2]))


def _vector_fits(log: SensorLog, attitude: str, models: tuple[str, ...]) -> dict[str, Any]:
    """``fit_vector`` of each model on one ``vector_data`` set (an EKF attitude is run once);
    a refusal is returned as its message."""
    src = log.meta.get("source", "<memory>")
    try:
        t, m, expected, what = vector_data(log, attitude)
    except LogError as e:
        return {mdl: str(e).split(": ", 1)[-1] for mdl in models}
    out: dict[str, Any] = {}
    for mdl in models:
        try:
            out[mdl] = fit_vector(m, expected, t=t, source=f"{src} [{what}]", reference=what, model=mdl)
        except ValueError as e:
            out[mdl] = str(e)
    return out


def run_pair(vehicle: int, duration_s: float | None = None) -> dict[str, Any]:
    """All figures of one calibration/evaluation pair (degrees unless named otherwise)."""
    cal_log = simulate("car", 2 * vehicle, vehicle_seed=vehicle, duration_s=duration_s)
    # The same drive with a reference INS (0.05-0.1 deg, slowly varying) instead of the truth.
    cal_ins = simulate("car", 2 * vehicle, vehicle_seed=vehicle, duration_s=duration_s, reference="ins")
    ev_log = simulate("car", 2 * vehicle + 1, vehicle_seed=vehicle, duration_s=duration_s)
    cals: dict[str, Any] = {}
    refusals: dict[str, str] = {}
    fits = {
        "harmonic": lambda: calibrate_harmonic(cal_log, "gps", roll_pitch="ref"),
        "harmonic_accel": lambda: calibrate_harmonic(cal_log, "gps", roll_pitch="accel"),
        "harmonic_centred": lambda: calibrate_harmonic(cal_log, "gps", roll_pitch="ref", centre="gps"),
        "harmonic_centred_accel": lambda: calibrate_harmonic(cal_log, "gps", roll_pitch="accel", centre="gps"),
        "ellipsoid": lambda: calibrate_ellipsoid(cal_log, "auto", level_fallback=False),
        # No attitude at all: the world-model field's horizontal and vertical strengths (the
        # simulator's, from its metadata, as the vector rows use), and pygeomag's WMM at the
        # drive's GPS position, which differs from the simulator's field by 1.4 uT in D.
        "ellipsoid_level": lambda: calibrate_ellipsoid(cal_log, "level"),
        "ellipsoid_level_wmm": lambda: calibrate_ellipsoid(without_field(cal_log), "level", date=WMM_DATE),
    }
    for name, fit in fits.items():
        try:
            cals[name] = fit()
        except LogError as e:
            refusals[name] = str(e).split(": ", 1)[-1]
    for suffix, log, attitude in (("", cal_log, "ref"), ("_ins", cal_ins, "ref"), ("_ekf", cal_log, "ekf"),
                                  ("_gps", cal_log, "gps")):
        for mdl, res in _vector_fits(log, attitude, ("general", "level")).items():
            name = ("vector" if mdl == "general" else "vector_level") + suffix
            if isinstance(res, str):
                refusals[name] = res.split(": ", 1)[-1]
            else:
                cals[name] = res
    t, e_raw = heading_errors(ev_log)
    clean = clean_mask(ev_log, t)
    row: dict[str, Any] = {"vehicle": vehicle, "refusals": refusals, "hard_iron_ratio": hard_iron_ratio(cal_log),
                           "uncal": rms_deg(e_raw[clean]), "uncal_all": rms_deg(e_raw)}
    for name, cal in cals.items():
        e = heading_errors(ev_log, cal)[1]
        row[name], row[f"{name}_all"] = rms_deg(e[clean]), rms_deg(e)
    for name in ("harmonic", "harmonic_centred"):
        if name in cals:
            row[f"{name}_fit_rms"] = math.degrees(cals[name].rms_residual)
    if "harmonic" in cals:
        e_h = heading_errors(ev_log, cals["harmonic"])[1]
        tilt = tilt_term(ev_log)
        pitch = np.abs(quat_to_euler(ev_log["ref"].data)[1])
        trunc = truncation_term(ev_log)
        row["tilt_term"] = rms_deg(tilt[clean])
        row["truncation_term"] = rms_deg(trunc[clean])
        row["harmonic_without_tilt_term"] = rms_deg((e_h - tilt)[clean])
        row["harmonic_without_both"] = rms_deg((e_h - tilt - trunc)[clean])
        row["pitch_bins"] = []
        for lo, hi in zip(PITCH_BINS_DEG[:-1], PITCH_BINS_DEG[1:]):
            k = clean & (pitch >= lo * DEG) & (pitch < hi * DEG)
            e_c = heading_errors(ev_log, cals["harmonic_centred"])[1] if "harmonic_centred" in cals else None
            row["pitch_bins"].append({"n": int(k.sum()), "harmonic": rms_deg(e_h[k]) if k.any() else None,
                                      "tilt_term": rms_deg(tilt[k]) if k.any() else None,
                                      "centred": rms_deg(e_c[k]) if k.any() and e_c is not None else None})
        row["hard_iron_z_uT"] = float(ev_log.meta["hard_iron_uT"][2])
    for name in RECOVERY_ROWS + ("ellipsoid",):
        if name in cals:
            row[f"{name}_recovery"] = calibration_recovery(cals[name], cal_log)
            if hasattr(cals[name], "conditioning"):
                row[f"{name}_sigma_b_uT"] = cals[name].conditioning["sigma_offset_uT"]
                row[f"{name}_cond"] = cals[name].conditioning["cond"]
    return row


ROW_LABELS = {
    "uncal": "none", "harmonic": "harmonic (paper), GPS course, ref tilt",
    "harmonic_accel": "harmonic (paper), GPS course, levelled tilt",
    "harmonic_centred": "harmonic centred (GPS level-model offset), GPS course, ref tilt",
    "harmonic_centred_accel": "harmonic centred, GPS course, levelled tilt (no reference at all)",
    "ellipsoid": "ellipsoid (3-D, auto)",
    "ellipsoid_level": "ellipsoid level (world-model field, no attitude)",
    "ellipsoid_level_wmm": "ellipsoid level (pygeomag WMM at the GPS position, no attitude)",
    "vector": "vector, true attitude", "vector_ins": "vector, reference INS attitude",
    "vector_ekf": "vector, EKF attitude without magnetometer", "vector_gps": "vector, GPS course + levelled tilt",
    "vector_level": "vector level model, true attitude", "vector_level_ins": "vector level model, reference INS",
    "vector_level_ekf": "vector level model, EKF attitude without magnetometer",
    "vector_level_gps": "vector level model, GPS course + levelled tilt",
}
VECTOR_ROWS = tuple(k for k in ROW_LABELS if k.startswith("vector"))
RECOVERY_ROWS = VECTOR_ROWS + ("ellipsoid_level", "ellipsoid_level_wmm")


def _stat(rows: list[dict[str, Any]], key: str) -> str:
    v = np.array([r[key] for r in rows if r.get(key) is not None], dtype=float)
    if not len(v):
        return "refused"
    return f"{v.mean():.3f} ± {v.std():.3f} (max {v.max():.3f}, n {len(v)})"


def report(rows: list[dict[str, Any]]) -> str:
    lines = [f"{len(rows)} pairs, vehicles {rows[0]['vehicle']}-{rows[-1]['vehicle']}: RMS magnetic heading "
             "error on the evaluation drives (deg), mean ± std over pairs",
             "| calibration | road anomalies excluded | all samples |", "|---|---|---|"]
    for key, label in ROW_LABELS.items():
        lines.append(f"| {label} | {_stat(rows, key)} | {_stat(rows, key + '_all')} |")
    for key in ROW_LABELS:
        refused = [r["refusals"][key] for r in rows if key in r["refusals"]]
        if refused:
            lines.append(f"{key} refused on {len(refused)} of {len(rows)} drives, e.g.: {refused[0]}")
    for key in ("harmonic", "harmonic_centred", "harmonic_centred_accel"):
        worst = [r[key] for r in rows if key in r]
        if worst:
            lines.append(f"{key}: {sum(w < 3.0 for w in worst)} of {len(rows)} evaluation drives below 3 deg, "
                         f"worst {max(worst):.2f} deg")
    lines.append(f"harmonic fit RMS on the calibration drives: {_stat(rows, 'harmonic_fit_rms')}")
    for key in RECOVERY_ROWS:
        rec = [r[f"{key}_recovery"] for r in rows if f"{key}_recovery" in r]
        if rec:
            h = np.array([x["hard_rel"] for x in rec]) * 100
            hh = np.array([x["hard_h_rel"] for x in rec]) * 100
            s = np.array([x["soft_rel"] for x in rec]) * 100
            d = np.array([x["soft_rel_dev"] for x in rec]) * 100
            lines.append(f"{key} recovery ({len(rec)}): |b_fit-b|/|b| mean {h.mean():.2f} % max {h.max():.2f} % "
                         f"(horizontal mean {hh.mean():.2f} % max {hh.max():.2f} %); "
                         f"||S_fit-S||/||S|| mean {s.mean():.3f} % max {s.max():.3f} %; "
                         f"||S_fit-S||/||S-I|| mean {d.mean():.2f} % max {d.max():.2f} %")
    lines.append("harmonic against r = |b_h|/H (horizontal error field over horizontal field), per vehicle:")
    for r in sorted(rows, key=lambda r: r["hard_iron_ratio"]):
        h = f"{r['harmonic']:.2f} deg" if "harmonic" in r else "refused (" + r["refusals"]["harmonic"].split(": ", 1)[-1][:60] + ")"
        c = f"{r['harmonic_centred']:.2f} deg" if "harmonic_centred" in r else "refused"
        lines.append(f"  r {r['hard_iron_ratio']:.2f}: vehicle {r['vehicle']}, uncalibrated {r['uncal']:.1f} deg, "
                     f"harmonic {h}, centred {c}")
    lines.append("harmonic residual on the evaluation drives, decomposed (RMS deg):")
    lines.append(f"  tilt term (distortion x tilt, incl. the vertical hard iron): {_stat(rows, 'tilt_term')}")
    lines.append(f"  truncation term (level error beyond 5 terms): {_stat(rows, 'truncation_term')}")
    lines.append(f"  residual minus tilt term: {_stat(rows, 'harmonic_without_tilt_term')}")
    lines.append(f"  residual minus both: {_stat(rows, 'harmonic_without_both')}")
    lines.append("harmonic residual vs |pitch| (RMS deg over all pairs' samples in the bin):")
    for i, (lo, hi) in enumerate(zip(PITCH_BINS_DEG[:-1], PITCH_BINS_DEG[1:])):
        b = [r["pitch_bins"][i] for r in rows if "pitch_bins" in r and r["pitch_bins"][i]["n"]]
        if b:
            n = sum(x["n"] for x in b)
            hr = math.sqrt(sum(x["n"] * x["harmonic"] ** 2 for x in b) / n)
            tt = math.sqrt(sum(x["n"] * x["tilt_term"] ** 2 for x in b) / n)
            bc = [x for x in b if x["centred"] is not None]
            cr = math.sqrt(sum(x["n"] * x["centred"] ** 2 for x in bc) / sum(x["n"] for x in bc)) if bc else math.nan
            lines.append(f"  |pitch| {lo:.0f}-{hi:.0f} deg: {n} samples, residual {hr:.2f}, tilt term {tt:.2f}, "
                         f"centred harmonic residual {cr:.2f}")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--first", type=int, default=1000, help="first vehicle seed (default 1000)")
    p.add_argument("--pairs", type=int, default=20, help="number of vehicles (default 20)")
    p.add_argument("--duration", type=float, default=None, help="drive length, s (default the scenario's)")
    p.add_argument("--json", default=None, help="write the per-pair figures to this JSON file")
    a = p.parse_args(argv)
    rows = []
    t0 = time.time()
    for v in range(a.first, a.first + a.pairs):
        rows.append(run_pair(v, a.duration))
        r = rows[-1]
        print(f"vehicle {v}: r {r['hard_iron_ratio']:.2f}, uncal {r['uncal']:.2f}, harmonic "
              f"{r.get('harmonic', float('nan')):.2f}, centred {r.get('harmonic_centred', float('nan')):.2f}, vector {r.get('vector', float('nan')):.3f}, vector_ekf "
              f"{r.get('vector_ekf', float('nan')):.3f}, ellipsoid level {r.get('ellipsoid_level', float('nan')):.3f} deg "
              f"({time.time() - t0:.0f} s)", file=sys.stderr)
    print(report(rows))
    if a.json:
        with open(a.json, "w") as f:
            json.dump(rows, f, indent=1)
    return 0


if __name__ == "__main__":
    sys.exit(main())
