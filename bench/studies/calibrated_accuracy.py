"""The EKF on distorted runs with a magnetometer calibration applied (issue 3, acceptance 4).

For scenario in (car, flight) and seed s in [first, first + seeds): the calibration drive is
``simulate(scenario, 10000 + s, vehicle_seed=s, reference="ins")`` (the same vehicle, another
trajectory, a Vitans-like reference INS); the evaluation run is ``simulate(scenario, s,
vehicle_seed=s)`` with the distortion on (the issue-2 run of seed s, same trajectory, noise and
turn-on biases, plus hard/soft iron and the disturbances). Calibrations: vector (attitude-aided,
reference INS), harmonic (car: GPS course; flight: the reference INS heading, since the course
is the track), the 3-D ellipsoid fit when it does not refuse. Each is applied by
``estimate(..., mag_cal=cal)``; the figures are the mean absolute roll/pitch/yaw errors (deg)
over the run, next to the undistorted run ``simulate(scenario, s, distortion=False)``.

The disturbances (car: road anomalies of 2-5 s; flight: an electrical load of 3-8 uT switched on
for 30-120 s, twice) are not part of any calibration: with a field calibration (vector,
ellipsoid) ``estimate`` turns on the EKF's online field-norm / dip gate (``estimate.FIELD_GATE``);
rows "..., no gate": the same without it; "..., norm screen": the field calibrated and screened
offline by ``mpo_ahrs.calibrate.screen_field`` (norm test, no truth used, gate off); "...,
disturbances masked": the magnetometer samples inside the simulator's disturbance intervals
dropped (an oracle). Car rows "vector level, EKF attitude", "harmonic centred" and "ellipsoid
level" (attitude independent, against the world-model field) use only what a car's user has (no
reference INS).

    python bench/studies/calibrated_accuracy.py [--first 1000] [--seeds 20] [--scenarios car flight] [--json F]
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from typing import Any

import numpy as np

from mpo_ahrs.calibrate import calibrate_ellipsoid, calibrate_harmonic, calibrate_vector, screen_field
from mpo_ahrs.estimate import estimate
from mpo_ahrs.evaluate import calibration_recovery, evaluate_log
from mpo_ahrs.log import LogError, SensorLog
from mpo_ahrs.sim import simulate


ANGLES = ("roll", "pitch", "yaw")
CALS = ("vector", "vector level, EKF attitude", "harmonic", "harmonic centred", "ellipsoid", "ellipsoid level")


def mean_abs(log: SensorLog, cal: Any = None, settings: dict[str, Any] | None = None) -> list[float]:
    est, _ = estimate(log, "ekf", mag_cal=cal, settings=settings)
    summary, _ = evaluate_log(est)
    return [summary["errors_deg"][a]["mean"] for a in ANGLES]


def masked(log: SensorLog) -> SensorLog:
    """The log without the magnetometer samples inside the simulated disturbance intervals."""
    t = log["mag"].t
    keep = np.ones(len(t), dtype=bool)
    for a, b in log.meta["mag_disturbance_intervals_s"]:
        keep &= ~((t >= a) & (t <= b))
    out = SensorLog(dict(log.streams), dict(log.meta))
    out.add("mag", t[keep], log["mag"].data[keep])
    return out


def run(scenario: str, seed: int) -> dict[str, Any]:
    cal_log = simulate(scenario, 10000 + seed, vehicle_seed=seed, reference="ins")
    ev = simulate(scenario, seed, vehicle_seed=seed)
    row: dict[str, Any] = {"seed": seed, "undistorted": mean_abs(simulate(scenario, seed, distortion=False)),
                           "uncalibrated": mean_abs(ev), "refusals": {}}
    fits = {
        "vector": lambda: calibrate_vector(cal_log, "ref"),
        "harmonic": lambda: calibrate_harmonic(cal_log, "gps" if scenario == "car" else "ref"),
        "ellipsoid": lambda: calibrate_ellipsoid(cal_log, "auto", level_fallback=False),
    }
    if scenario == "car":
        # What a car's user has: no reference INS, the EKF without magnetometer and the GPS course.
        fits["vector level, EKF attitude"] = lambda: calibrate_vector(cal_log, "ekf", model="level")
        fits["harmonic centred"] = lambda: calibrate_harmonic(cal_log, "gps", roll_pitch="accel", centre="gps")
        # No attitude at all: the level ellipsoid against the world-model field.
        fits["ellipsoid level"] = lambda: calibrate_ellipsoid(cal_log, "level")
    for name, fit in fits.items():
        try:
            cal = fit()
        except LogError as e:
            row["refusals"][name] = str(e).split(": ", 1)[-1]
            continue
        row[name] = mean_abs(ev, cal)
        if not name.startswith("harmonic"):
            row.setdefault("recovery", {})[name] = calibration_recovery(cal, cal_log)
            row[f"{name}, no gate"] = mean_abs(ev, cal, {"mag_rejection": False})
            row[f"{name}, norm screen"] = mean_abs(screen_field(ev, cal))
        row[f"{name}, disturbances masked"] = mean_abs(masked(ev), cal)
    return row


def table(scenario: str, rows: list[dict[str, Any]]) -> str:
    keys = ["undistorted", "uncalibrated"]
    for name in CALS:
        keys += [name, f"{name}, no gate", f"{name}, norm screen", f"{name}, disturbances masked"]
    und = np.array([r["undistorted"] for r in rows])
    lines = [f"{scenario}, seeds {rows[0]['seed']}-{rows[-1]['seed']}: EKF mean absolute error (deg), mean ± std "
             "over seeds; Δ = mean difference to the undistorted runs of the same seeds (max over seeds)",
             "| calibration | runs | roll | pitch | yaw | Δ roll | Δ pitch | Δ yaw |", "|---|---|---|---|---|---|---|---|"]
    for key in keys:
        have = [i for i, r in enumerate(rows) if key in r]
        if not have:
            continue
        v = np.array([rows[i][key] for i in have])
        d = v - und[have]
        cells = [f"{v[:, k].mean():.3f} ± {v[:, k].std():.3f}" for k in range(3)]
        cells += [f"{d[:, k].mean():+.3f} ({d[:, k].max():+.3f})" for k in range(3)]
        lines.append(f"| {key} | {len(have)} | " + " | ".join(cells) + " |")
    for name in CALS:
        rec = [r["recovery"][name] for r in rows if name in r.get("recovery", {})]
        if rec:
            hb, hs = (np.array([x[k] for x in rec]) * 100 for k in ("hard_rel", "soft_rel"))
            lines.append(f"{name} recovery ({len(rec)} fits): |b_fit - b| / |b| mean {hb.mean():.2f} % median "
                         f"{np.median(hb):.2f} % max {hb.max():.2f} % ({np.sum(hb < 5)} within 5 %); "
                         f"||S_fit - S|| / ||S|| mean {hs.mean():.2f} % max {hs.max():.2f} %")
    for name in CALS:
        refused = [r["refusals"][name] for r in rows if name in r["refusals"]]
        if refused:
            lines.append(f"{name} refused on {len(refused)} of {len(rows)} calibration drives, e.g.: {refused[0]}")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--first", type=int, default=1000)
    p.add_argument("--seeds", type=int, default=20)
    p.add_argument("--scenarios", nargs="+", default=["car", "flight"], choices=["car", "flight"])
    p.add_argument("--json", default=None, help="write the per-seed figures to this JSON file")
    a = p.parse_args(argv)
    out: dict[str, list[dict[str, Any]]] = {}
    t0 = time.time()
    for scenario in a.scenarios:
        rows = out.setdefault(scenario, [])
        for s in range(a.first, a.first + a.seeds):
            rows.append(run(scenario, s))
            r = rows[-1]
            print(f"{scenario} {s}: undistorted yaw {r['undistorted'][2]:.3f}, vector {r.get('vector', [0, 0, np.nan])[2]:.3f}, "
                  f"harmonic {r.get('harmonic', [0, 0, np.nan])[2]:.3f} deg ({time.time() - t0:.0f} s)", file=sys.stderr)
        print(table(scenario, rows) + "\n", flush=True)
    if a.json:
        with open(a.json, "w") as f:
            json.dump(out, f, indent=1)
    return 0


if __name__ == "__main__":
    sys.exit(main())
