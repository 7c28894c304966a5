"""Cost and accuracy of the MPO's gain-recomputation policies on a 20-minute car run.

    python bench/speed/mpo_policies.py [--seed 1000] [--repeats 3] [--json F]

For each policy: the gain computations, the CPU time per sample of the core's batch call (median
of ``--repeats`` runs through ``mpo_ahrs.bench.speed.time_calls``, one core, simulation
excluded), the multiple of real time, the largest Euler difference from the every-step policy
(the paper's) and the mean absolute roll/pitch/yaw errors against the truth.
"""

from __future__ import annotations

import argparse
import json

import numpy as np

from mpo_ahrs.bench.speed import pin_one_core, time_calls
from mpo_ahrs.estimate import estimate, make_estimator
from mpo_ahrs.evaluate import evaluate_log
from mpo_ahrs.rotations import wrap_pi
from mpo_ahrs.sim import simulate

ANGLES = ("roll", "pitch", "yaw")
POLICIES = {
    "every-step": {"gain_policy": "every-step"},
    "on-change 0.05": {"gain_policy": "on-change", "gain_param": 0.05},
    "on-change 0.01": {"gain_policy": "on-change", "gain_param": 0.01},
    "on-change 0.2": {"gain_policy": "on-change", "gain_param": 0.2},
    "periodic 1 s": {"gain_policy": "periodic", "gain_param": 1.0},
}


def policies(seed: int, repeats: int) -> dict:
    log = simulate("car", seed, distortion=False)
    imu, mag, gps = log["imu"], log["mag"], log["gps"]
    duration, n = log.duration(), len(imu)
    runs: dict[str, tuple] = {}

    def case(label: str, settings: dict):
        def setup():
            return make_estimator("mpo", log.meta, settings)

        def run(est):
            runs[label] = (est.process(imu.t, imu.data, mag.t, mag.data, gps.t, gps.data), est.stats())

        return setup, run

    times = time_calls({label: case(label, s) for label, s in POLICIES.items()}, repeats, warmup=False)
    rows, ref_euler = {}, None
    for label, settings in POLICIES.items():
        out, stats = runs[label]
        cpu = times[label]["cpu_s"]
        est_log, _ = estimate(log, "mpo", settings)
        summary, _ = evaluate_log(est_log)
        if ref_euler is None:
            ref_euler = out["euler"]
        rows[label] = {
            "cpu_s": cpu,
            "samples_per_s": n / cpu,
            "x_real_time": duration / cpu,
            "gains": stats.get("gains_computed"),
            "gain_failures": stats.get("gains_failed"),
            "us_per_sample": 1e6 * cpu / n,
            "mean_abs_deg": [summary["errors_deg"][k]["mean"] for k in ANGLES],
            "max_diff_vs_every_step_deg": float(np.degrees(np.abs(wrap_pi(out["euler"] - ref_euler))).max()),
        }
    print(f"car seed {seed}: {n} samples, {duration:.0f} s, one core")
    print(f"{'policy':16s}{'gains':>8s}{'us/sample':>11s}{'x real time':>13s}{'max diff deg':>14s}   mean abs roll/pitch/yaw deg")
    for k, r in rows.items():
        print(f"{k:16s}{r['gains']:8d}{r['us_per_sample']:11.2f}{r['x_real_time']:13.0f}{r['max_diff_vs_every_step_deg']:14.4f}   "
              + " / ".join(f"{v:.3f}" for v in r["mean_abs_deg"]))
    return rows


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--seed", type=int, default=1000)
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--json")
    a = p.parse_args()
    pin_one_core()
    res = policies(a.seed, a.repeats)
    if a.json:
        with open(a.json, "w") as f:
            json.dump(res, f, indent=1)


if __name__ == "__main__":
    main()
