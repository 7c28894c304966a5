"""Read and write speed of the log formats (median of several runs).

    python bench/io_bench.py [--samples 1000000] [--csv-rows 100000] [--runs 5]

HDF5: a log of ``--samples`` IMU samples (100 Hz) plus a 50 Hz magnetometer and a 5 Hz GPS, read
whole (with and without validation) and in chunks. CSV: ``--csv-rows`` IMU rows. Files go to a
temporary directory that is removed afterwards.
"""

from __future__ import annotations

import argparse
import statistics
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

from mpo_ahrs.io import iter_chunks, read_log, write_log
from mpo_ahrs.log import SensorLog
from mpo_ahrs.validate import G0


def make_log(n_imu: int, seed: int = 0) -> SensorLog:
    """A log at rest with noise: IMU at 100 Hz, magnetometer at 50 Hz, GPS at 5 Hz."""
    rng = np.random.default_rng(seed)
    t = np.arange(n_imu) * 0.01
    log = SensorLog(meta={"source": "io_bench"})
    log.add(
        "imu",
        t,
        np.hstack([rng.normal(0, 0.01, (n_imu, 3)), rng.normal(0, 0.05, (n_imu, 3)) - [0, 0, G0]]),
    )
    tm = t[::2] + 0.003
    log.add("mag", tm, rng.normal(0, 0.3, (len(tm), 3)) + [20.0, 1.0, 44.0])
    tg = t[::20]
    log.add(
        "gps",
        tg,
        np.column_stack(
            [
                np.full(len(tg), 47.3),
                np.full(len(tg), 8.5),
                rng.normal(500, 1, len(tg)),
                rng.normal(0, 0.1, (len(tg), 3)),
            ]
        ),
    )
    return log


def median_time(func: Callable[[], object], runs: int) -> tuple[float, float]:
    """Median wall-clock and CPU seconds of ``runs`` calls (CPU time is the figure to trust on a
    machine shared with other jobs)."""
    wall, cpu = [], []
    for _ in range(runs):
        start, start_cpu = time.perf_counter(), time.process_time()
        func()
        wall.append(time.perf_counter() - start)
        cpu.append(time.process_time() - start_cpu)
    return statistics.median(wall), statistics.median(cpu)


def consume_chunks(path: Path, max_samples: int) -> int:
    return sum(len(s) for chunk in iter_chunks(path, max_samples) for s in chunk.streams.values())


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--samples", type=int, default=1_000_000, help="IMU samples of the HDF5 log"
    )
    parser.add_argument("--csv-rows", type=int, default=100_000, help="IMU rows of the CSV log")
    parser.add_argument("--runs", type=int, default=5)
    args = parser.parse_args()

    with tempfile.TemporaryDirectory() as tmp:
        log = make_log(args.samples)
        total = sum(len(s) for s in log.streams.values())
        h5 = Path(tmp) / "bench.h5"
        rows = []
        rows.append(("HDF5 write", total, median_time(lambda: write_log(log, h5), args.runs)))
        rows.append(("HDF5 read, validated", total, median_time(lambda: read_log(h5), args.runs)))
        rows.append(
            (
                "HDF5 read, no validation",
                total,
                median_time(lambda: read_log(h5, validate=False), args.runs),
            )
        )
        rows.append(
            (
                "HDF5 iter_chunks(200 000)",
                total,
                median_time(lambda: consume_chunks(h5, 200_000), args.runs),
            )
        )
        imu_only = SensorLog({"imu": log["imu"]})
        rows.append(
            (
                "HDF5 read, 10^6 IMU only" if args.samples == 1_000_000 else "HDF5 read, IMU only",
                args.samples,
                _imu_only_read(imu_only, Path(tmp) / "imu.h5", args.runs),
            )
        )

        small = SensorLog({"imu": log["imu"].slice(0, args.csv_rows)})
        csv = Path(tmp) / "bench.csv"
        runs = max(1, args.runs // 2)
        rows.append(("CSV write", args.csv_rows, median_time(lambda: write_log(small, csv), runs)))
        rows.append(
            ("CSV read, validated", args.csv_rows, median_time(lambda: read_log(csv), runs))
        )

    print(f"{'operation':32s} {'samples/rows':>12s} {'wall s':>8s} {'CPU s':>8s} {'CPU/10^6':>9s}")
    for name, n, (wall, cpu) in rows:
        print(f"{name:32s} {n:12d} {wall:8.3f} {cpu:8.3f} {cpu / n * 1e6:9.3f}")


def _imu_only_read(log: SensorLog, path: Path, runs: int) -> tuple[float, float]:
    write_log(log, path)
    return median_time(lambda: read_log(path), runs)


if __name__ == "__main__":
    main()
