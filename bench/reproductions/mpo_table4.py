"""The paper's Table 4: the MPO's horizon T_p and number of Kautz terms N against the EKF.

    python bench/reproductions/mpo_table4.py [--seeds 1000:1020] [--json F]

Flight scenario, distortion off, T_p in {2, 4} s and N in {5, 10}: the mean over seeds of the
mean and standard deviation of the absolute roll/pitch/yaw errors (deg), and the CPU time per
sample of ``estimate`` (one run per seed through ``mpo_ahrs.bench.speed.time_calls``, one core;
median over seeds).
"""

from __future__ import annotations

import argparse
import json

import numpy as np
from tqdm import tqdm

from mpo_ahrs.bench.speed import pin_one_core, time_calls
from mpo_ahrs.estimate import estimate
from mpo_ahrs.evaluate import evaluate_log
from mpo_ahrs.sim import simulate

ANGLES = ("roll", "pitch", "yaw")


def table4(seeds: str) -> dict:
    lo, hi = (int(x) for x in seeds.split(":"))
    configs: dict[str, dict | None] = {f"MPO Tp={tp:g} N={n}": {"horizon": tp, "terms": n}
                                       for tp, n in ((2, 5), (2, 10), (4, 5), (4, 10))}
    configs["EKF"] = None
    results: dict[str, list] = {k: [] for k in configs}
    cost: dict[str, list] = {k: [] for k in configs}
    for seed in tqdm(range(lo, hi), desc="flight"):
        log = simulate("flight", seed, distortion=False)
        n = len(log["imu"])
        outputs = {}

        def run(label: str, settings: dict | None):
            return lambda: outputs.__setitem__(label, estimate(log, "ekf" if settings is None else "mpo", settings)[0])

        times = time_calls({label: run(label, s) for label, s in configs.items()}, 1, warmup=False)
        for label in configs:
            cost[label].append(1e6 * times[label]["cpu_s"] / n)
            s, _ = evaluate_log(outputs[label])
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
    p.add_argument("--seeds", default="1000:1020")
    p.add_argument("--json")
    a = p.parse_args()
    pin_one_core()
    res = table4(a.seeds)
    if a.json:
        with open(a.json, "w") as f:
            json.dump(res, f, indent=1)


if __name__ == "__main__":
    main()
