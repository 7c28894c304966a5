"""Accuracy of the estimators on the reporting seeds, in the layout of the paper's Tables 2-3.

For each scenario and estimator: the mean over seeds of the per-run mean and standard deviation
of the absolute roll/pitch/yaw errors (deg), with the spread (std) of those over seeds.

    python bench/reproductions/report_accuracy.py --seeds 1000:1020 [--distortion] [--json out.json]
"""

from __future__ import annotations

import argparse
import json

import numpy as np
from tqdm import tqdm

from mpo_ahrs.estimate import estimate
from mpo_ahrs.evaluate import evaluate_log
from mpo_ahrs.sim import simulate

ANGLES = ("roll", "pitch", "yaw")


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--seeds", default="1000:1020")
    p.add_argument("--estimators", default="ekf,mpo")
    p.add_argument("--distortion", action="store_true", help="keep the vehicle's magnetic distortion")
    p.add_argument("--json")
    a = p.parse_args()
    lo, hi = (int(x) for x in a.seeds.split(":"))
    ests = a.estimators.split(",")
    out: dict = {}
    for scenario in ("car", "flight"):
        rows = {e: [] for e in ests}
        for seed in tqdm(range(lo, hi), desc=scenario):
            log = simulate(scenario, seed, distortion=a.distortion)
            for e in ests:
                res, _ = estimate(log, e)
                s, _ = evaluate_log(res)
                rows[e].append([[s["errors_deg"][k][st] for k in ANGLES] for st in ("mean", "std")])
        out[scenario] = {}
        print(f"\n{scenario}, seeds {lo}-{hi - 1}: mean over seeds (± spread over seeds), deg")
        print(f"{'':22s}" + "".join(f"{k:>18s}" for k in ANGLES))
        for e in ests:
            arr = np.array(rows[e])  # seeds x (mean,std) x angle
            m, sd = arr.mean(axis=0), arr.std(axis=0)
            out[scenario][e] = {"mean": m.tolist(), "spread": sd.tolist(), "per_seed": arr.tolist()}
            for j, st in enumerate(("mean abs", "std of abs")):
                print(f"{e.upper() + ' ' + st:22s}" + "".join(f"{m[j, i]:10.3f} ±{sd[j, i]:6.3f}" for i in range(3)))
    if a.json:
        with open(a.json, "w") as f:
            json.dump(out, f, indent=1)


if __name__ == "__main__":
    main()
