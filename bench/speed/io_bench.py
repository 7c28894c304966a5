"""Read and write speed of the log formats (median of several runs).

    python bench/speed/io_bench.py [--samples 1000000] [--csv-rows 100000] [--runs 5] [--csv-only]

HDF5: a log of ``--samples`` IMU samples (100 Hz) plus a 50 Hz magnetometer and a 5 Hz GPS, read
whole (with and without validation) and in chunks. CSV: ``--csv-rows`` IMU rows, in our format and
as a user's file read through a mapping. Files go to a temporary directory that is removed
afterwards. ``--csv-only`` skips the HDF5 figures.
"""

from __future__ import annotations

import argparse
import tempfile
from collections.abc import Callable
from pathlib import Path

import numpy as np

from mpo_ahrs.bench.speed import time_calls
from mpo_ahrs.io import iter_chunks, read_log, write_log
from mpo_ahrs.log import SensorLog
from mpo_ahrs.readers import read_mapped_csv
from mpo_ahrs.validate import G0

#: The user's file of the mapped-CSV figure: time in ms, deg/s, g.
USER_MAPPING = {
    "time": "t_ms", "time_unit": "ms",
    "imu": {"gyro": ["gx", "gy", "gz"], "gyro_unit": "deg/s", "accel": ["ax", "ay", "az"], "accel_unit": "g"},
}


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
    machine shared with other jobs); each case runs on its own, after the files it reads exist."""
    t = time_calls({"call": func}, runs, warmup=False)["call"]
    return t["wall_s"], t["cpu_s"]


def consume_chunks(path: Path, max_samples: int) -> int:
    return sum(len(s) for chunk in iter_chunks(path, max_samples) for s in chunk.streams.values())


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--samples", type=int, default=1_000_000, help="IMU samples of the HDF5 log"
    )
    parser.add_argument("--csv-rows", type=int, default=100_000, help="IMU rows of the CSV log")
    parser.add_argument("--runs", type=int, default=5)
    parser.add_argument("--csv-only", action="store_true", help="only the CSV figures")
    args = parser.parse_args()

    with tempfile.TemporaryDirectory() as tmp:
        rows = [] if args.csv_only else _h5_rows(make_log(args.samples), Path(tmp), args.runs)
        small = SensorLog({"imu": make_log(args.csv_rows)["imu"]})
        csv = Path(tmp) / "bench.csv"
        runs = max(1, args.runs // 2)
        rows.append(("CSV write", args.csv_rows, median_time(lambda: write_log(small, csv), runs)))
        rows.append(
            ("CSV read, validated", args.csv_rows, median_time(lambda: read_log(csv), runs))
        )
        user = Path(tmp) / "user.csv"
        _write_user_csv(small, user)
        rows.append(
            (
                "user CSV read, mapping",
                args.csv_rows,
                median_time(lambda: read_mapped_csv(user, mapping=USER_MAPPING), runs),
            )
        )

    print(f"{'operation':32s} {'samples/rows':>12s} {'wall s':>8s} {'CPU s':>8s} {'CPU/10^6':>9s} {'rows/s':>9s}")
    for name, n, (wall, cpu) in rows:
        print(f"{name:32s} {n:12d} {wall:8.3f} {cpu:8.3f} {cpu / n * 1e6:9.3f} {n / wall:9.0f}")


def _write_user_csv(log: SensorLog, path: Path) -> None:
    """The IMU stream as a user's export: ms, deg/s, g, shortest round-trip floats."""
    imu = log["imu"]
    table = np.column_stack([imu.t * 1000.0, np.degrees(imu.data[:, :3]), imu.data[:, 3:] / G0])
    with open(path, "w") as f:
        f.write("t_ms,gx,gy,gz,ax,ay,az\n")
        f.writelines(",".join(map(repr, row)) + "\n" for row in table.tolist())


def _h5_rows(log: SensorLog, tmp: Path, runs: int) -> list:
    total = sum(len(s) for s in log.streams.values())
    h5 = tmp / "bench.h5"
    rows = [
        ("HDF5 write", total, median_time(lambda: write_log(log, h5), runs)),
        ("HDF5 read, validated", total, median_time(lambda: read_log(h5), runs)),
        ("HDF5 read, no validation", total, median_time(lambda: read_log(h5, validate=False), runs)),
        ("HDF5 iter_chunks(200 000)", total, median_time(lambda: consume_chunks(h5, 200_000), runs)),
    ]
    n = len(log["imu"])
    label = "HDF5 read, 10^6 IMU only" if n == 1_000_000 else "HDF5 read, IMU only"
    rows.append((label, n, _imu_only_read(SensorLog({"imu": log["imu"]}), tmp / "imu.h5", runs)))
    return rows


def _imu_only_read(log: SensorLog, path: Path, runs: int) -> tuple[float, float]:
    write_log(log, path)
    return median_time(lambda: read_log(path), runs)


if __name__ == "__main__":
    main()
