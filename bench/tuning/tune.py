"""Tune an estimator's defaults on the tuning seeds (0-99) of the car and flight scenarios.

Prints, for each candidate setting, the mean absolute roll/pitch/yaw error (deg) averaged over
the seeds, and the candidate with the lowest sum. Reporting seeds (1000+) are never used here.

    python bench/tuning/tune.py --scenario flight --seeds 0:100:5
    python bench/tuning/tune.py --estimator mpo --scenario car
    python bench/tuning/tune.py --estimator mpo --scenario flight --distortion both \
        --grid '{"q_scale": [30, 100, 300], "heading_noise": [0.05, 0.15, 0.25, 0.35, 0.5]}'

``--distortion``: "off" (default) simulates without magnetic distortion; "calibrated" with it,
each vehicle calibrated as ``mpo-ahrs paper`` does (its harmonic fit on the vehicle's own
calibration drives); "both" scores the two together.
"""

from __future__ import annotations

import argparse
import itertools
import json

import numpy as np
from tqdm import tqdm

from mpo_ahrs.estimate import estimate
from mpo_ahrs.evaluate import evaluate_log
from mpo_ahrs.paper import calibrate_vehicle
from mpo_ahrs.sim import simulate

GRIDS = {
    "ekf": {
        # Noise densities, rad·√s (0.02-0.06 and 0.03-0.1 rad per sample at the simulator's 100 Hz).
        "tilt_noise": [0.002, 0.0035, 0.006],
        "heading_noise": [0.003, 0.005, 0.01],
        "bias_walk": [1e-5, 3e-5, 1e-4],
    },
    "mpo": {"q_scale": [1.0, 3.0, 10.0, 30.0, 100.0]},
}


def seeds_from(spec: str) -> list[int]:
    start, stop, *step = (int(x) for x in spec.split(":"))
    seeds = list(range(start, stop, step[0] if step else 1))
    if any(s >= 1000 for s in seeds):
        raise SystemExit("tuning uses seeds below 1000 only; 1000+ are for reporting")
    return seeds


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--scenario", choices=["car", "flight"], required=True)
    p.add_argument("--estimator", choices=sorted(GRIDS), default="ekf")
    p.add_argument("--seeds", default="0:100:5", help="start:stop[:step] within 0-99 (default 0:100:5)")
    p.add_argument("--distortion", choices=["off", "calibrated", "both"], default="off",
                   help="magnetic distortion of the runs (default off; see above)")
    p.add_argument("--grid", type=json.loads, help="the grid as JSON {setting: [values]} (default: the estimator's)")
    p.add_argument("--json", help="write all results here")
    a = p.parse_args()
    seeds = seeds_from(a.seeds)
    runs = []  # (log, calibration or None)
    for s in tqdm(seeds, desc="simulate"):
        if a.distortion in ("off", "both"):
            runs.append((simulate(a.scenario, s, distortion=False), None))
        if a.distortion in ("calibrated", "both"):
            cal, *_ = calibrate_vehicle(a.scenario, s, None)
            runs.append((simulate(a.scenario, s, vehicle_seed=s), cal))
    grid = a.grid or GRIDS[a.estimator]
    names = list(grid)
    results = []
    for values in tqdm(list(itertools.product(*grid.values())), desc="grid"):
        settings = dict(zip(names, values))
        errs = []
        for log, cal in runs:
            out, _ = estimate(log, a.estimator, settings, mag_cal=cal)
            summary, _ = evaluate_log(out)
            errs.append([summary["errors_deg"][k]["mean"] for k in ("roll", "pitch", "yaw")])
        m = np.mean(errs, axis=0)
        results.append({"settings": settings, "mean_abs_deg": m.tolist(), "score": float(m.sum())})
    results.sort(key=lambda r: r["score"])
    for r in results[:10]:
        print(json.dumps(r))
    if a.json:
        with open(a.json, "w") as f:
            json.dump(results, f, indent=1)


if __name__ == "__main__":
    main()
