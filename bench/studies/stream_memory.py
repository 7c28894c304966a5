"""Streaming a long log: peak memory and time of ``estimate_file``, and streamed == in memory.

    python bench/studies/stream_memory.py [--hours 24] [--chunk 1000000] [--dir /tmp] [--json out.json]

1. Writes a synthetic log chunk by chunk with ``mpo_ahrs.io.LogWriter`` (HDF5, never the whole
   log in memory): IMU at ``--rate`` Hz (default 1 kHz, so 86.4 million samples in 24 h), a
   magnetometer at ``--mag-rate`` Hz and GPS at 1 Hz. The sensor sits still while it rolls,
   pitches and turns a circle a minute, with gyro bias and noise.
2. Runs ``mpo_ahrs.estimate.estimate_file`` on it (EKF, ``chunk_samples=--chunk``) in a fresh
   Python process, which reports its wall and CPU time and its peak resident memory
   (``getrusage(RUSAGE_SELF).ru_maxrss``), so that generating the log does not count; its RSS is
   also sampled during the run, to show that it stays flat.
3. Checks that ``estimate`` in memory on the first ``--check-hours`` of the same file (read with
   ``iter_log_chunks``) equals the first rows of the streamed output bit for bit: the estimator
   is causal, so the later samples cannot change those rows.

The files (about 0.45 GB per hour at the defaults, input plus output) go to a temporary folder in
``--dir``, removed at the end unless ``--keep``. Exits non-zero if the check fails.
"""

from __future__ import annotations

import argparse
import json
import resource
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import h5py
import numpy as np

from mpo_ahrs.estimate import estimate, estimate_file
from mpo_ahrs.io import LogWriter, iter_log_chunks
from mpo_ahrs.log import SensorLog

G_N = np.array([0.0, 0.0, 9.80665])  # gravity, NED, m/s^2
M_N = np.array([26.4, 2.7, 39.9])  # Earth's field, NED, uT
GYRO_BIAS = np.array([0.004, -0.003, 0.002])  # rad/s
SITE = (47.3, 8.5, 500.0)  # lat deg, lon deg, alt m
# Stream time offsets (s), so that the three streams interleave rather than share timestamps.
MAG_OFFSET, GPS_OFFSET = 0.0003, 0.0005
BYTES_PER_SAMPLE = {"imu": 7 * 8, "mag": 4 * 8, "gps": 7 * 8, "est": 8 * 8}


def _dcm_zyx(roll: np.ndarray, pitch: np.ndarray, yaw: np.ndarray) -> np.ndarray:
    """C_b^n = Rz(yaw) Ry(pitch) Rx(roll), shape (n, 3, 3)."""
    sf, cf, st, ct, sp, cp = (np.sin(roll), np.cos(roll), np.sin(pitch), np.cos(pitch),
                              np.sin(yaw), np.cos(yaw))
    return np.stack([
        np.stack([cp * ct, cp * st * sf - sp * cf, cp * st * cf + sp * sf], -1),
        np.stack([sp * ct, sp * st * sf + cp * cf, sp * st * cf - cp * sf], -1),
        np.stack([-st, ct * sf, ct * cf], -1),
    ], -2)


def _attitude(t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Body rates (rad/s, FRD) and C_b^n at times ``t`` of the periodic motion."""
    wr, wp, wy = 2 * np.pi / 20, 2 * np.pi / 30, 2 * np.pi / 60
    roll, pitch, yaw = 0.2 * np.sin(wr * t), 0.1 * np.sin(wp * t), wy * t
    droll, dpitch = 0.2 * wr * np.cos(wr * t), 0.1 * wp * np.cos(wp * t)
    sf, cf, st, ct = np.sin(roll), np.cos(roll), np.sin(pitch), np.cos(pitch)
    # Body rates from Euler rates (inverse of the paper's (4)).
    omega = np.column_stack([droll - wy * st, dpitch * cf + wy * sf * ct, -dpitch * sf + wy * cf * ct])
    return omega, _dcm_zyx(roll, pitch, yaw)


def _stream_times(start_s: float, stop_s: float, rate: float, offset: float) -> np.ndarray:
    """Sample times k / rate + offset in [start_s, stop_s), k integer (no accumulated error)."""
    k0 = int(np.ceil((start_s - offset) * rate - 1e-9))
    k1 = int(np.ceil((stop_s - offset) * rate - 1e-9))
    return np.arange(max(k0, 0), k1) / rate + offset


def synthetic_block(start_s: float, stop_s: float, rate: float, mag_rate: float, seed: int) -> SensorLog:
    """The samples of every stream in [start_s, stop_s); blocks of one seed join seamlessly."""
    rng = np.random.default_rng([seed, int(round(start_s * 1000))])
    log = SensorLog()
    t = _stream_times(start_s, stop_s, rate, 0.0)
    omega, c_bn = _attitude(t)
    gyro = omega + GYRO_BIAS + rng.normal(0.0, 0.003, omega.shape)
    accel = -np.einsum("kji,j->ki", c_bn, G_N) + rng.normal(0.0, 0.05, omega.shape)
    log.add("imu", t, np.hstack([gyro, accel]))
    tm = _stream_times(start_s, stop_s, mag_rate, MAG_OFFSET)
    _, c_bn_m = _attitude(tm)
    log.add("mag", tm, np.einsum("kji,j->ki", c_bn_m, M_N) + rng.normal(0.0, 0.2, (len(tm), 3)))
    tg = _stream_times(start_s, stop_s, 1.0, GPS_OFFSET)
    gps = np.column_stack([
        np.full(len(tg), SITE[0]), np.full(len(tg), SITE[1]), SITE[2] + rng.normal(0.0, 1.0, len(tg)),
        rng.normal(0.0, 0.05, (len(tg), 3)),
    ])
    log.add("gps", tg, gps)
    return log


def write_synthetic(path: Path, hours: float, rate: float, mag_rate: float, block_s: float, seed: int) -> dict[str, int]:
    """Writes the log block by block; returns the sample count per stream."""
    meta = {"source": f"bench/studies/stream_memory.py synthetic, seed {seed}", "vehicle": "unknown"}
    counts = {"imu": 0, "mag": 0, "gps": 0}
    end = hours * 3600.0
    with LogWriter(path, list(counts), meta) as writer:
        start = 0.0
        while start < end:
            stop = min(start + block_s, end)
            block = synthetic_block(start, stop, rate, mag_rate, seed)
            writer.append(block)
            for kind in counts:
                counts[kind] += len(block[kind])
            start = stop
    return counts


def child_estimate(in_path: str, out_path: str, chunk: int) -> None:
    """Runs in the fresh process: stream the estimate and print the measurements as JSON."""
    w0, c0 = time.perf_counter(), time.process_time()
    flags = estimate_file(in_path, out_path, "ekf", chunk_samples=chunk)
    wall, cpu = time.perf_counter() - w0, time.process_time() - c0
    peak_kib = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss  # KiB on Linux
    print(json.dumps({"wall_s": wall, "cpu_s": cpu, "peak_rss_mib": peak_kib / 1024, "flags": flags}))


def run_child(log_path: Path, est_path: Path, chunk: int) -> tuple[dict[str, Any], list[float]]:
    """Runs ``child_estimate`` in a fresh interpreter; returns its report and its resident
    memory (MiB) sampled every 0.2 s."""
    proc = subprocess.Popen(
        [sys.executable, __file__, "--_child", str(log_path), str(est_path), str(chunk)],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )
    rss: list[float] = []
    status = Path(f"/proc/{proc.pid}/status")
    while proc.poll() is None:
        try:
            line = next(x for x in status.read_text().splitlines() if x.startswith("VmRSS:"))
            rss.append(int(line.split()[1]) / 1024)
        except (OSError, StopIteration):
            pass  # the process is just starting or ending
        time.sleep(0.2)
    out, err = proc.communicate()
    if proc.returncode != 0:
        raise SystemExit(f"the estimating process failed:\n{err}")
    return json.loads(out.strip().splitlines()[-1]), rss


def first_hours(path: Path, seconds: float, chunk: int) -> SensorLog:
    """The samples before ``seconds`` of every stream, read with ``iter_log_chunks``."""
    pieces: dict[str, list[tuple[np.ndarray, np.ndarray]]] = {}
    meta: dict[str, Any] = {}
    for i, c in enumerate(iter_log_chunks(path, max_samples=chunk)):
        if i == 0:
            meta = c.meta
        starts = [s.t[0] for s in c.streams.values() if len(s)]
        if starts and min(starts) >= seconds:
            break
        for kind, s in c.streams.items():
            keep = s.t < seconds
            pieces.setdefault(kind, []).append((s.t[keep], s.data[keep]))
    log = SensorLog(meta=meta)
    for kind, parts in pieces.items():
        log.add(kind, np.concatenate([p[0] for p in parts]), np.concatenate([p[1] for p in parts]))
    return log


def bit_equal(a: np.ndarray, b: np.ndarray) -> bool:
    """Same shape and the same bits (so -0.0 differs from 0.0, and NaN payloads count)."""
    return a.shape == b.shape and a.dtype == b.dtype and np.array_equal(a.view(np.uint64), b.view(np.uint64))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--hours", type=float, default=24.0, help="log duration, hours (default 24)")
    parser.add_argument("--rate", type=float, default=1000.0, help="IMU rate, Hz (default 1000)")
    parser.add_argument("--mag-rate", type=float, default=100.0, help="magnetometer rate, Hz (default 100)")
    parser.add_argument("--chunk", type=int, default=1_000_000,
                        help="chunk_samples of estimate_file: samples of all streams per chunk (default 10^6)")
    parser.add_argument("--check-hours", type=float, default=1.0,
                        help="duration compared against the in-memory estimate, hours (default 1)")
    parser.add_argument("--block-s", type=float, default=600.0, help="seconds generated per write (default 600)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--dir", type=Path, default=Path("/tmp"), help="where the files go (default /tmp)")
    parser.add_argument("--keep", action="store_true", help="keep the files (their folder is printed)")
    parser.add_argument("--json", type=Path, help="also write the results to this JSON file")
    args = parser.parse_args()
    if args.hours <= 0 or args.rate <= 0 or args.mag_rate <= 0 or args.chunk < 1:
        parser.error("--hours, --rate, --mag-rate and --chunk must be positive")

    secs = args.hours * 3600
    need = secs * (args.rate * (BYTES_PER_SAMPLE["imu"] + BYTES_PER_SAMPLE["est"])
                   + args.mag_rate * BYTES_PER_SAMPLE["mag"] + BYTES_PER_SAMPLE["gps"])
    free = shutil.disk_usage(args.dir).free
    print(f"files need about {need / 1e9:.1f} GB; {free / 1e9:.1f} GB free in {args.dir}")
    if need > 0.9 * free:
        raise SystemExit(f"not enough space in {args.dir}: choose another --dir or fewer --hours")

    tmp = Path(tempfile.mkdtemp(prefix="stream_memory_", dir=args.dir))
    log_path, est_path = tmp / "log.h5", tmp / "est.h5"
    result: dict[str, Any] = {"hours": args.hours, "rate_hz": args.rate, "mag_rate_hz": args.mag_rate,
                              "chunk_samples": args.chunk}
    try:
        w0 = time.perf_counter()
        result["samples"] = write_synthetic(log_path, args.hours, args.rate, args.mag_rate, args.block_s, args.seed)
        result["generate_s"] = time.perf_counter() - w0
        result["log_bytes"] = log_path.stat().st_size
        print(f"wrote {result['samples']} samples, {result['log_bytes'] / 1e9:.2f} GB, in {result['generate_s']:.0f} s")

        child, rss = run_child(log_path, est_path, args.chunk)
        result.update({"estimate_" + k: v for k, v in child.items()})
        # Bounded memory shows as a flat RSS: the second half of the run peaks no higher.
        half = len(rss) // 2
        result["rss_max_first_half_mib"] = max(rss[:half], default=0.0)
        result["rss_max_second_half_mib"] = max(rss[half:], default=0.0)
        result["est_bytes"] = est_path.stat().st_size
        n_imu = result["samples"]["imu"]
        print(f"estimate_file: {child['wall_s']:.1f} s wall, {child['cpu_s']:.1f} s CPU "
              f"({n_imu / child['wall_s'] / 1e6:.2f} M IMU samples/s), peak RSS {child['peak_rss_mib']:.0f} MiB "
              f"(sampled: {result['rss_max_first_half_mib']:.0f} MiB in the first half of the run, "
              f"{result['rss_max_second_half_mib']:.0f} MiB in the second)")

        w0 = time.perf_counter()
        part = first_hours(log_path, args.check_hours * 3600, args.chunk)
        _, res = estimate(part, "ekf")
        n = len(res.t)
        with h5py.File(est_path, "r") as f:
            t_stream, d_stream = f["est/t"][:n], f["est/data"][:n]
        d_memory = np.hstack([res.quat, res.gyro_bias])
        equal = bit_equal(t_stream, res.t) and bit_equal(d_stream, d_memory)
        result.update({"check_rows": n, "check_bit_identical": equal, "check_s": time.perf_counter() - w0})
        print(f"first {args.check_hours:g} h ({n} rows): streamed {'==' if equal else '!='} in memory, bit for bit")
    finally:
        if args.keep:
            print(f"files kept in {tmp}")
        else:
            shutil.rmtree(tmp)
    if args.json:
        args.json.write_text(json.dumps(result, indent=2))
    if not result.get("check_bit_identical"):
        raise SystemExit(1)


if __name__ == "__main__":
    if len(sys.argv) == 5 and sys.argv[1] == "--_child":
        child_estimate(sys.argv[2], sys.argv[3], int(sys.argv[4]))
    else:
        main()
