"""Cost per sample of the error-state MPO for each gain-recomputation policy, next to the ESKF.

    python bench/esmpo_cost.py [--samples 200000] [--reps 3]

9D batch runs (``process``) on the synthetic 100 Hz data of ``mpo_ahrs.bench.speed`` (``mpo-ahrs bench speed``), one core.
Reported per case: CPU microseconds per sample (median over repetitions) and the gain
computations per run. ``every-step`` recomputes the gains at each IMU sample (the paper's
policy) and is run on a tenth of the samples to keep the benchmark short.
"""

from __future__ import annotations

import argparse
import os
import statistics
import time

import numpy as np

from mpo_ahrs import _core
from mpo_ahrs.bench.speed import synthetic

CASES = {
    "eskf": (_core.PyEskf, {}),
    "esmpo on-change 0.05": (_core.PyEsmpo, {"gain_policy": "on-change", "gain_param": 0.05}),
    "esmpo periodic 1 s": (_core.PyEsmpo, {"gain_policy": "periodic", "gain_param": 1.0}),
    "esmpo every-step": (_core.PyEsmpo, {"gain_policy": "every-step"}),
}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--samples", type=int, default=200_000)
    ap.add_argument("--reps", type=int, default=3)
    ap.add_argument("--cpu", type=int, default=0)
    args = ap.parse_args()
    os.sched_setaffinity(0, {args.cpu})
    d = synthetic(args.samples)
    imu = np.ascontiguousarray(np.hstack([d["gyr"], d["acc"]]))
    print(f"{'case':22s} {'samples':>8s} {'us/sample (CPU)':>16s} {'gains':>8s}")
    for name, (cls, kw) in CASES.items():
        n = args.samples // 10 if "every-step" in name else args.samples
        t, mag, im = d["t"][:n], np.ascontiguousarray(d["mag"][:n]), np.ascontiguousarray(imu[:n])
        cpu, gains = [], 0
        for _ in range(args.reps):
            est = cls(**kw)
            c0 = time.process_time()
            est.process(t, im, t, mag)
            cpu.append(time.process_time() - c0)
            gains = int(est.stats().get("gains_computed", 0))
        print(f"{name:22s} {n:8d} {statistics.median(cpu) / n * 1e6:16.3f} {gains:8d}")


if __name__ == "__main__":
    main()
