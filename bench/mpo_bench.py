"""MPO benchmarks (issue 4): gain-recomputation policies and the horizon/terms sweep (Table 4).

    python bench/mpo_bench.py policies [--seed 1000]      # 20-min 100 Hz car run, one core
    python bench/mpo_bench.py table4 [--seeds 1000:1020]  # flight, T_p in {2, 4} s, N in {5, 10}

Times are medians of repeated runs in this process, pinned to one core; "real time" is the
log's duration over the wall time of the estimator alone (simulation excluded).
"""

from __future__ import annotations

import argparse
import json
import os
import time

import numpy as np
from tqdm import tqdm

from mpo_ahrs.estimate import estimate, make_estimator
from mpo_ahrs.evaluate import evaluate_log
from mpo_ahrs.sim import simulate

ANGLES = ("roll", "pitch", "yaw")
POLICIES = {
    "every-step": {"gain_policy": "every-step"},
    "on-change 0.05": {"gain_policy": "on-change", "gain_param": 0.05},
    "on-change 0.01": {"gain_policy": "on-change", "gain_param": 0.01},
    "on-change 0.2": {"gain_policy": "on-change", "gain_param": 0.2},
    "periodic 1 s": {"gain_policy": "periodic", "gain_param": 1.0},
}


def timed_run(log, name: str, settings: dict, repeats: int) -> tuple[float, dict, dict]:
    """Median wall time of the core's batch call, the outputs and the estimator's stats."""
    imu, mag, gps = log["imu"], log["mag"], log["gps"]
    times, out, stats = [], None, {}
    for _ in range(repeats):
        est = make_estimator(name, log.meta, settings)
        t0 = time.perf_counter()
        out = est.process(imu.t, imu.data, mag.t, mag.data, gps.t, gps.data)
        times.append(time.perf_counter() - t0)
        stats = est.stats()
    return float(np.median(times)), out, stats


def policies(a: argparse.Namespace) -> dict:
    log = simulate("car", a.seed, distortion=False)
    duration = log.duration()
    n = len(log["imu"])
    rows, ref_euler = {}, None
    for label, settings in POLICIES.items():
        wall, out, stats = timed_run(log, "mpo", settings, a.repeats)
        est_log, _ = estimate(log, "mpo", settings)
        summary, _ = evaluate_log(est_log)
        if ref_euler is None:
            ref_euler = out["euler"]
        d = np.degrees(np.abs(np.angle(np.exp(1j * (out["euler"] - ref_euler)))))
        rows[label] = {
            "wall_s": wall,
            "samples_per_s": n / wall,
            "x_real_time": duration / wall,
            "gains": stats.get("gains_computed"),
            "gain_failures": stats.get("gains_failed"),
            "us_per_sample": 1e6 * wall / n,
            "mean_abs_deg": [summary["errors_deg"][k]["mean"] for k in ANGLES],
            "max_diff_vs_every_step_deg": float(d.max()),
        }
    print(f"car seed {a.seed}: {n} samples, {duration:.0f} s, one core")
    print(f"{'policy':16s}{'gains':>8s}{'us/sample':>11s}{'x real time':>13s}{'max diff deg':>14s}   mean abs roll/pitch/yaw deg")
    for k, r in rows.items():
        print(f"{k:16s}{r['gains']:8d}{r['us_per_sample']:11.2f}{r['x_real_time']:13.0f}{r['max_diff_vs_every_step_deg']:14.4f}   "
              + " / ".join(f"{v:.3f}" for v in r["mean_abs_deg"]))
    return rows


def table4(a: argparse.Namespace) -> dict:
    lo, hi = (int(x) for x in a.seeds.split(":"))
    configs = {f"MPO Tp={tp:g} N={n}": {"horizon": tp, "terms": n} for tp, n in ((2, 5), (2, 10), (4, 5))}
    configs["MPO Tp=4 N=10"] = {"horizon": 4.0, "terms": 10}
    results = {k: [] for k in [*configs, "EKF"]}
    cost = {k: [] for k in results}
    for seed in tqdm(range(lo, hi), desc="flight"):
        log = simulate("flight", seed, distortion=False)
        n = len(log["imu"])
        for label, settings in [*configs.items(), ("EKF", None)]:
            name = "ekf" if settings is None else "mpo"
            t0 = time.perf_counter()
            est_log, _ = estimate(log, name, settings)
            cost[label].append(1e6 * (time.perf_counter() - t0) / n)
            s, _ = evaluate_log(est_log)
            results[label].append([[s["errors_deg"][k][st] for k in ANGLES] for st in ("mean", "std")])
    out = {}
    print(f"\nflight, seeds {lo}-{hi - 1}: mean over seeds of the mean / std of |error| (deg), cost per sample")
    print(f"{'':18s}" + "".join(f"{'mean ' + k:>11s}" for k in ANGLES) + "".join(f"{'std ' + k:>11s}" for k in ANGLES) + f"{'us/sample':>11s}")
    for label, rows in results.items():
        arr = np.mean(np.array(rows), axis=0)
        out[label] = {"mean": arr[0].tolist(), "std": arr[1].tolist(), "us_per_sample": float(np.median(cost[label]))}
        print(f"{label:18s}" + "".join(f"{v:11.4f}" for v in arr[0]) + "".join(f"{v:11.4f}" for v in arr[1])
              + f"{out[label]['us_per_sample']:11.2f}")
    return out


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = p.add_subparsers(dest="what", required=True)
    a1 = sub.add_parser("policies")
    a1.add_argument("--seed", type=int, default=1000)
    a1.add_argument("--repeats", type=int, default=3)
    a2 = sub.add_parser("table4")
    a2.add_argument("--seeds", default="1000:1020")
    for q in (a1, a2):
        q.add_argument("--json")
    a = p.parse_args()
    if hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, {sorted(os.sched_getaffinity(0))[0]})
    res = policies(a) if a.what == "policies" else table4(a)
    if a.json:
        with open(a.json, "w") as f:
            json.dump(res, f, indent=1)


if __name__ == "__main__":
    main()
