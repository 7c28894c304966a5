"""Cost per sample of the error-state MPO for each gain-recomputation policy, next to the ESKF.

    python bench/speed/esmpo_cost.py [--samples 200000] [--reps 3]

9D batch runs (``process``) on the synthetic 100 Hz data of ``mpo_ahrs.bench.speed`` (``mpo-ahrs bench speed``), one core.
Reported per case: CPU microseconds per sample (median over repetitions) and the gain
computations per run. ``every-step`` recomputes the gains at each IMU sample (the paper's
policy) and is run on a tenth of the samples to keep the benchmark short.
"""

from __future__ import annotations

import argparse

import numpy as np

from mpo_ahrs.bench.speed import pin_one_core, synthetic, time_calls
from mpo_ahrs.estimators import Eskf, Esmpo

#: The core's defaults but for the gain policy; no unit checks inside the timing.
CASES = {
    "eskf": (Eskf, {}),
    "esmpo on-change 0.05": (Esmpo, {"gain_policy": "on-change", "gain_param": 0.05}),
    "esmpo periodic 1 s": (Esmpo, {"gain_policy": "periodic", "gain_param": 1.0}),
    "esmpo every-step": (Esmpo, {"gain_policy": "every-step"}),
}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--samples", type=int, default=200_000)
    ap.add_argument("--reps", type=int, default=3)
    ap.add_argument("--cpu", type=int, default=None)
    args = ap.parse_args()
    pin_one_core(args.cpu)
    d = synthetic(args.samples)
    imu = np.ascontiguousarray(np.hstack([d["gyr"], d["acc"]]))
    counts, cases, estimators = {}, {}, {}
    for label, (cls, settings) in CASES.items():
        n = args.samples // 10 if "every-step" in label else args.samples
        t, mag, im = d["t"][:n], np.ascontiguousarray(d["mag"][:n]), np.ascontiguousarray(imu[:n])
        counts[label] = n

        def setup(label=label, cls=cls, settings=settings):
            estimators[label] = cls(check_units=False, **settings)
            return estimators[label]

        cases[label] = (setup, lambda est, t=t, im=im, mag=mag: est.process(t, im, t, mag))
    times = time_calls(cases, args.reps, warmup=False)
    print(f"{'case':22s} {'samples':>8s} {'us/sample (CPU)':>16s} {'gains':>8s}")
    for label, n in counts.items():
        gains = int(estimators[label].stats().get("gains_computed", 0))
        print(f"{label:22s} {n:8d} {times[label]['cpu_s'] / n * 1e6:16.3f} {gains:8d}")


if __name__ == "__main__":
    main()
