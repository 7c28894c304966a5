"""Batch throughput on one core: our EKF called from Python against VQF's C++ ``updateBatch``.

    python bench/throughput.py [--samples 1000000] [--reps 7] [--data synthetic|car] [--json out.json]

Cases, all on the same arrays (gyro rad/s, specific force m/s^2, field uT; FRD, 100 Hz):

* ``ekf 9D``: ``PyEkf().process(t, imu, t, mag)``, gyro-bias states on (the default settings);
* ``ekf 6D``: ``PyEkf().process(t, imu)``, no magnetometer;
* ``eskf 9D`` / ``eskf 6D``: the same with the error-state Kalman filter ``PyEskf()`` (defaults:
  bias states, rest detection, disturbance rejection);
* ``vqf 9D`` / ``vqf 6D``: ``vqf.VQF(0.01).updateBatch(gyr, acc[, mag])`` with default parameters.

Each repetition builds a fresh estimator and runs the whole batch; the cases are interleaved so
that a change of load on this shared machine affects them alike, and the process is pinned to one
core. Reported: the median over repetitions of wall-clock and of CPU time (the figure to trust
when other jobs share the core), as samples per second, and ours / VQF. Input preparation (column
stacking, contiguity) is outside the timings for both.
"""

from __future__ import annotations

import argparse
import importlib.metadata
import json
import os
import platform
import statistics
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import vqf

from mpo_ahrs import _core

DT = 0.01


def synthetic(n: int, seed: int = 0) -> dict[str, np.ndarray]:
    """``n`` samples at 100 Hz of a sensor rolling (0.2 rad, 20 s period), pitching (0.1 rad,
    30 s) and turning one circle a minute, with gyro bias and uniform noise; as
    ``crates/core/benches/estimators.rs``."""
    rng = np.random.default_rng(seed)
    t = np.arange(n) * DT
    wr, wp, wy = 2 * np.pi / 20, 2 * np.pi / 30, 2 * np.pi / 60
    roll, pitch, yaw = 0.2 * np.sin(wr * t), 0.1 * np.sin(wp * t), wy * t
    droll, dpitch = 0.2 * wr * np.cos(wr * t), 0.1 * wp * np.cos(wp * t)
    sf, cf, st, ct = np.sin(roll), np.cos(roll), np.sin(pitch), np.cos(pitch)
    # Body rates from Euler rates (inverse of SYSTEM.md (4)).
    gyr = np.column_stack([droll - wy * st, dpitch * cf + wy * sf * ct, -dpitch * sf + wy * cf * ct])
    c_bn = _dcm_zyx(roll, pitch, yaw)  # (n, 3, 3) body-to-NED
    g_n = np.array([0.0, 0.0, 9.80665])
    m_n = np.array([26.4, 2.7, 39.9])
    acc = -np.einsum("kji,j->ki", c_bn, g_n)  # C_n^b (-g_n)
    mag = np.einsum("kji,j->ki", c_bn, m_n)
    gyr += [0.004, -0.003, 0.002] + rng.uniform(-0.005, 0.005, (n, 3))
    acc += rng.uniform(-0.05, 0.05, (n, 3))
    mag += rng.uniform(-0.3, 0.3, (n, 3))
    return {"t": t, "gyr": gyr, "acc": acc, "mag": mag}


def _dcm_zyx(roll: np.ndarray, pitch: np.ndarray, yaw: np.ndarray) -> np.ndarray:
    """C_b^n = Rz(yaw) Ry(pitch) Rx(roll), shape (n, 3, 3)."""
    sf, cf, st, ct, sp, cp = (np.sin(roll), np.cos(roll), np.sin(pitch), np.cos(pitch),
                              np.sin(yaw), np.cos(yaw))
    return np.stack([
        np.stack([cp * ct, cp * st * sf - sp * cf, cp * st * cf + sp * sf], -1),
        np.stack([sp * ct, sp * st * sf + cp * cf, sp * st * cf - cp * sf], -1),
        np.stack([-st, ct * sf, ct * cf], -1),
    ], -2)


def simulated_car() -> dict[str, np.ndarray]:
    """The 20-minute 100 Hz ``car`` run of seed 0 (IMU and magnetometer share timestamps)."""
    from mpo_ahrs.sim import simulate

    log = simulate("car", 0)
    imu, mag = log["imu"], log["mag"]
    if not np.array_equal(imu.t, mag.t):
        raise SystemExit("the simulated magnetometer is not sampled with the IMU")
    return {"t": imu.t, "gyr": imu.data[:, :3], "acc": imu.data[:, 3:], "mag": mag.data}


def cases(d: dict[str, np.ndarray]) -> dict[str, Callable[[], object]]:
    t = np.ascontiguousarray(d["t"])
    imu = np.ascontiguousarray(np.hstack([d["gyr"], d["acc"]]))
    gyr, acc, mag = (np.ascontiguousarray(d[k], dtype=np.float64) for k in ("gyr", "acc", "mag"))
    dt = float(np.median(np.diff(t)))
    return {
        "ekf 9D": lambda: _core.PyEkf().process(t, imu, t, mag),
        "ekf 6D": lambda: _core.PyEkf().process(t, imu),
        "eskf 9D": lambda: _core.PyEskf().process(t, imu, t, mag),
        "eskf 6D": lambda: _core.PyEskf().process(t, imu),
        "vqf 9D": lambda: vqf.VQF(dt).updateBatch(gyr, acc, mag),
        "vqf 6D": lambda: vqf.VQF(dt).updateBatch(gyr, acc),
    }


def measure(funcs: dict[str, Callable[[], object]], reps: int) -> dict[str, dict[str, list[float]]]:
    """Wall-clock and CPU seconds of each case per repetition, cases interleaved."""
    times: dict[str, dict[str, list[float]]] = {k: {"wall": [], "cpu": []} for k in funcs}
    for f in funcs.values():  # warm-up: page in code and data once
        f()
    for _ in range(reps):
        for name, f in funcs.items():
            w0, c0 = time.perf_counter(), time.process_time()
            f()
            times[name]["cpu"].append(time.process_time() - c0)
            times[name]["wall"].append(time.perf_counter() - w0)
    return times


def machine_info() -> dict[str, Any]:
    cpu = "unknown"
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    core_file = Path(_core.__file__)
    return {
        "cpu": cpu,
        "logical_cpus": os.cpu_count(),
        "pinned_to": sorted(os.sched_getaffinity(0)),
        "load_average_at_start": os.getloadavg(),
        "python": platform.python_version(),
        "numpy": np.__version__,
        "vqf": importlib.metadata.version("vqf"),
        "mpo_ahrs_core": f"{core_file.name}, built {time.ctime(core_file.stat().st_mtime)}",
        "platform": platform.platform(),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--samples", type=int, default=1_000_000,
                        help="samples of the synthetic data (default 10^6); ignored with --data car")
    parser.add_argument("--reps", type=int, default=7, help="repetitions per case (median; >= 7 advised)")
    parser.add_argument("--data", choices=["synthetic", "car"], default="synthetic",
                        help="synthetic arrays (default) or the simulated 20-min car run, seed 0")
    parser.add_argument("--cpu", type=int, default=0, help="core to pin the process to (default 0)")
    parser.add_argument("--json", type=Path, help="also write the results to this JSON file")
    args = parser.parse_args()
    if args.reps < 1:
        parser.error("--reps must be at least 1")

    os.sched_setaffinity(0, {args.cpu})
    info = machine_info()
    data = synthetic(args.samples) if args.data == "synthetic" else simulated_car()
    n = len(data["t"])
    times = measure(cases(data), args.reps)

    rows: dict[str, dict[str, float]] = {}
    for name, tt in times.items():
        wall, cpu = statistics.median(tt["wall"]), statistics.median(tt["cpu"])
        rows[name] = {"wall_s": wall, "cpu_s": cpu, "samples_per_s_wall": n / wall, "samples_per_s_cpu": n / cpu}
    ratios = {
        f"{ours} {dim}": {
            "wall": rows[f"{ours} {dim}"]["samples_per_s_wall"] / rows[f"vqf {dim}"]["samples_per_s_wall"],
            "cpu": rows[f"{ours} {dim}"]["samples_per_s_cpu"] / rows[f"vqf {dim}"]["samples_per_s_cpu"],
        }
        for ours in ("ekf", "eskf")
        for dim in ("9D", "6D")
    }

    print(f"{n} samples ({args.data}), median of {args.reps} repetitions, pinned to core {args.cpu}")
    for key, value in info.items():
        print(f"  {key}: {value}")
    print(f"{'case':8s} {'wall s':>8s} {'CPU s':>8s} {'Msamples/s (wall)':>18s} {'Msamples/s (CPU)':>17s}")
    for name, r in rows.items():
        print(f"{name:8s} {r['wall_s']:8.3f} {r['cpu_s']:8.3f} "
              f"{r['samples_per_s_wall'] / 1e6:18.3f} {r['samples_per_s_cpu'] / 1e6:17.3f}")
    for case, r in ratios.items():
        print(f"{case} / VQF: {r['cpu']:.2f} (CPU time), {r['wall']:.2f} (wall-clock)")

    if args.json:
        result = {"samples": n, "data": args.data, "reps": args.reps, "machine": info,
                  "results": rows, "ratio_ours_over_vqf": ratios, "raw_times_s": times}
        args.json.write_text(json.dumps(result, indent=2))


if __name__ == "__main__":
    main()
