"""Single precision against double: the C library built with the feature ``f32`` against the
same library in f64 (both without std or allocator, the same settings through the same calls)
on held-out simulated car and flight runs and on BROAD trials.

For each run and estimator (EKF, ESKF): the attitude difference between the two (the angle
between their quaternions, deg; mean and largest over the run), the gyro-bias difference, the
share of output rows whose status flags agree, and the RMSE against the reference of each (total
attitude error, deg; BROAD: its scored samples). Both run the C example
(crates/ffi/examples/replay.c; compiled with -DMPO_AHRS_F32 for the f32 library), fed the log as
text with every value printed exactly. The settings are the presets' (car, aircraft, handheld)
without magnetometer calibration, so the RMSEs are not those of the results pages.

    python bench/studies/f32_accuracy.py [--seeds 1000 1001 1002] [--duration 600]
        [--broad 02 10 27] [--data ../shared/data/broad] [--json out.json]
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import tempfile
from pathlib import Path

import numpy as np

from mpo_ahrs.bench.metric import trial_rmse
from mpo_ahrs.bench.trials import find_trials, load_trial, select_trials
from mpo_ahrs.estimators import event_lines
from mpo_ahrs.log import SensorLog
from mpo_ahrs.sim import simulate

ROOT = Path(__file__).resolve().parents[2]
DATA = Path(os.environ.get("MPO_AHRS_SHARED", ROOT.parent / "shared")) / "data"
TARGET = ROOT / "target" / "f32"
NAMES = ("ekf", "eskf")


def build_replay(out_dir: Path, single: bool) -> Path:
    """The static library without std (``single``: in f32, in a target directory of its own) and
    the C example linked against it."""
    cargo, gcc = shutil.which("cargo"), shutil.which("gcc")
    if not (cargo and gcc):
        raise SystemExit("this study needs cargo and gcc")
    target = TARGET if single else ROOT / "target"
    features = ["--features", "f32"] if single else []
    subprocess.run([cargo, "build", "--quiet", "-p", "mpo-ahrs-ffi", "--profile", "firmware", *features,
                    "--target-dir", str(target)], cwd=ROOT, check=True)
    exe = out_dir / ("replay_f32" if single else "replay_f64")
    ffi = ROOT / "crates" / "ffi"
    subprocess.run([gcc, "-std=c99", "-O2", *(["-DMPO_AHRS_F32"] if single else []), "-I", str(ffi / "include"),
                    str(ffi / "examples" / "replay.c"), str(target / "firmware" / "libmpo_ahrs.a"), "-lm", "-o", str(exe)],
                   check=True)
    return exe


def attitude_angle_deg(q1: np.ndarray, q2: np.ndarray) -> np.ndarray:
    """Angle (deg) between the rotations of two quaternion arrays (n, 4)."""
    dot = np.abs(np.sum(q1 * q2, axis=1)) / (np.linalg.norm(q1, axis=1) * np.linalg.norm(q2, axis=1))
    return np.degrees(2.0 * np.arccos(np.clip(dot, 0.0, 1.0)))


def replay(exe: Path, work: Path, name: str, preset: str, declination: float) -> np.ndarray:
    """The example's output rows for the events in ``work``."""
    rows = work / f"{exe.name}.csv"
    done = subprocess.run([str(exe), name, preset, repr(declination), str(work / "events.csv"), str(rows)],
                          capture_output=True, text=True)
    if done.returncode != 0:
        raise SystemExit(f"replay failed: {done.stderr}")
    return np.loadtxt(rows, delimiter=",", ndmin=2)


def compare(exes: tuple[Path, Path], work: Path, log: SensorLog, preset: str, declination: float,
            ref: np.ndarray, scored: np.ndarray) -> list[dict[str, float]]:
    """Each estimator on one run in f64 and f32: their differences and RMSEs."""
    with (work / "events.csv").open("w") as f:
        f.writelines(event_lines(log))
    out = []
    for name in NAMES:
        d, s = (replay(exe, work, name, preset, declination) for exe in exes)
        diff = attitude_angle_deg(s[:, :4], d[:, :4])
        out.append({
            "estimator": name,
            "mean_diff_deg": float(diff.mean()),
            "max_diff_deg": float(diff.max()),
            "max_bias_diff": float(np.max(np.abs(s[:, 7:10] - d[:, 7:10]))),
            "flags_equal": float(np.mean(s[:, 13] == d[:, 13])),
            "rmse_f64_deg": trial_rmse(d[:, :4], ref, scored)["total"],
            "rmse_f32_deg": trial_rmse(s[:, :4] / np.linalg.norm(s[:, :4], axis=1, keepdims=True), ref, scored)["total"],
        })
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seeds", type=int, nargs="+", default=[1000, 1001, 1002], help="held-out simulation seeds")
    ap.add_argument("--duration", type=float, default=600.0, help="simulated run length, s")
    ap.add_argument("--broad", nargs="*", default=["02", "10", "27"], help="BROAD trial numbers (none: skip)")
    ap.add_argument("--data", type=Path, default=DATA / "broad", help="the BROAD data folder")
    ap.add_argument("--json", type=Path, help="also write the rows as JSON")
    a = ap.parse_args()

    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        work = Path(tmp)
        exes = (build_replay(work, single=False), build_replay(work, single=True))
        for scenario in ("car", "flight"):
            for seed in a.seeds:
                log = simulate(scenario, seed, duration_s=a.duration)
                ref = log["ref"].data
                decl = float(np.radians(log.meta.get("declination_deg", 0.0)))
                for r in compare(exes, work, log, "car" if scenario == "car" else "aircraft", decl, ref,
                                 np.ones(len(ref), bool)):
                    rows.append({"run": f"{scenario} {seed}", **r})
                    print(rows[-1], flush=True)
        for path in select_trials(find_trials(a.data), a.broad) if a.broad else []:
            tr = load_trial(str(path))
            log = SensorLog().add("imu", tr.t, tr.imu).add("mag", tr.t, tr.mag)
            for r in compare(exes, work, log, "handheld", 0.0, tr.ref, tr.scored):
                rows.append({"run": f"BROAD {tr.name}", **r})
                print(rows[-1], flush=True)

    print("\n| run | estimator | mean / max attitude difference (deg) | bias difference (rad/s) | flags equal | RMSE f64 → f32 (deg) |")
    print("|---|---|---|---|---|---|")
    for r in rows:
        print(f"| {r['run']} | {r['estimator']} | {r['mean_diff_deg']:.2e} / {r['max_diff_deg']:.2e} | {r['max_bias_diff']:.1e} | "
              f"{r['flags_equal']:.4f} | {r['rmse_f64_deg']:.4f} → {r['rmse_f32_deg']:.4f} |")
    if a.json:
        a.json.write_text(json.dumps(rows, indent=1))


if __name__ == "__main__":
    main()
