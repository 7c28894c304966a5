"""Throughput: samples per second on one core for every algorithm through its fastest API.

Every algorithm's ``runner`` (the library call alone: ``process`` batch for ours,
``VQF.updateBatch`` and ``offlineVQF``, Fusion's per-sample ``update`` loop, the ``ahrs`` array
constructors) runs on the same synthetic arrays; the frame conversion and the input preparation
are outside the timing. Repetitions of all cases are interleaved so that a change of load on a
shared machine affects them alike, and the process is pinned to one core; the figure to trust
is CPU time (median over repetitions), wall-clock is reported beside it. The pure-Python peers
run on the first ``SLOW_SAMPLES`` samples only (their cost per sample is constant).

Beside the batch calls, the streaming per-sample call from Python (``<name>-stream`` cases, on the
first ``STREAM_SAMPLES`` samples): ours through the public ``update_imu``, ``update_mag`` and
``output``, VQF through its ``update`` and ``getQuat9D``/``getQuat6D``, one call of each per
sample, as a loop feeding a filter sample by sample would make them.
"""

from __future__ import annotations

import os
import platform
import statistics
import time
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from ..rotations import euler_to_dcm
from . import algorithms
from .trials import Trial

__all__ = ["synthetic", "synthetic_trial", "time_calls", "pin_one_core", "measure", "speed_table", "machine_info",
           "SLOW_SAMPLES", "STREAM_SAMPLES", "STREAMING"]

#: Samples given to the algorithms without a compiled batch path (a full run would take minutes).
SLOW_SAMPLES = {"fusion": 200_000, "madgwick": 20_000, "mahony": 20_000, "ahrs-ekf": 10_000}

#: Samples of the streaming cases (a Python loop: its cost per sample is constant).
STREAM_SAMPLES = 20_000


def synthetic(n: int, rate: float = 100.0, seed: int = 0) -> dict[str, np.ndarray]:
    """``n`` samples at ``rate`` Hz of a sensor (FRD axes, NED) rolling (0.2 rad, 20 s period),
    pitching (0.1 rad, 30 s) and turning one circle a minute, with gyro bias and uniform noise;
    gyro rad/s, specific force m/s^2, field µT."""
    rng = np.random.default_rng(seed)
    t = np.arange(n) / rate
    wr, wp, wy = 2 * np.pi / 20, 2 * np.pi / 30, 2 * np.pi / 60
    roll, pitch, yaw = 0.2 * np.sin(wr * t), 0.1 * np.sin(wp * t), wy * t
    droll, dpitch = 0.2 * wr * np.cos(wr * t), 0.1 * wp * np.cos(wp * t)
    sf, cf, st, ct = np.sin(roll), np.cos(roll), np.sin(pitch), np.cos(pitch)
    # Body rates from Euler rates (the inverse of the Z-Y-X Euler kinematics).
    gyr = np.column_stack([droll - wy * st, dpitch * cf + wy * sf * ct, -dpitch * sf + wy * cf * ct])
    c_bn = euler_to_dcm(roll, pitch, yaw)  # (n, 3, 3) body-to-NED
    acc = -np.einsum("kji,j->ki", c_bn, [0.0, 0.0, 9.80665])  # C_n^b (−g_n)
    mag = np.einsum("kji,j->ki", c_bn, [26.4, 2.7, 39.9])
    gyr += [0.004, -0.003, 0.002] + rng.uniform(-0.005, 0.005, (n, 3))
    acc += rng.uniform(-0.05, 0.05, (n, 3))
    mag += rng.uniform(-0.3, 0.3, (n, 3))
    return {"t": t, "gyr": gyr, "acc": acc, "mag": mag}


def synthetic_trial(n: int, rate: float = 100.0) -> Trial:
    """``synthetic`` as a ``Trial`` (no reference) for the algorithms' runners."""
    d = synthetic(n, rate)
    return Trial("synthetic", "", (), rate, d["t"], np.ascontiguousarray(np.hstack([d["gyr"], d["acc"]])),
                 np.ascontiguousarray(d["mag"]), np.full((n, 4), np.nan), np.zeros(n, bool))


def _truncate(tr: Trial, n: int) -> Trial:
    return Trial(tr.name, tr.path, tr.groups, tr.rate, tr.t[:n].copy(), np.ascontiguousarray(tr.imu[:n]),
                 np.ascontiguousarray(tr.mag[:n]), tr.ref[:n], tr.scored[:n])


def _stream_ours(name: str) -> Callable[[Trial, bool], object]:
    """Our estimator ``name`` fed sample by sample through its public streaming calls."""

    def run(tr: Trial, nine_d: bool) -> object:
        from ..estimate import make_estimator

        est = make_estimator(name, algorithms.BROAD_META, check_units=False)
        gyr, acc, mag = list(tr.imu[:, :3]), list(tr.imu[:, 3:]), list(tr.mag)
        out = None
        for k, t in enumerate(tr.t.tolist()):
            est.update_imu(t, gyr[k], acc[k])
            if nine_d:
                est.update_mag(t, mag[k])
            out = est.output()
        return out

    return run


def _stream_vqf(tr: Trial, nine_d: bool) -> object:
    """VQF fed sample by sample through its ``update``."""
    import vqf

    f = vqf.VQF(1.0 / tr.rate)
    gyr, acc = list(np.ascontiguousarray(tr.imu[:, :3])), list(np.ascontiguousarray(tr.imu[:, 3:]))
    mag = list(np.ascontiguousarray(tr.mag))
    out = None
    for k in range(len(tr.t)):
        if nine_d:
            f.update(gyr[k], acc[k], mag[k])
            out = f.getQuat9D()
        else:
            f.update(gyr[k], acc[k])
            out = f.getQuat6D()
    return out


#: The streaming runners, by algorithm: ``run(trial, nine_d)``.
STREAMING: dict[str, Callable[[Trial, bool], object]] = {
    **{n: _stream_ours(n) for n in algorithms.OURS}, "vqf": _stream_vqf}


#: A case of :func:`time_calls`: a call, or ``(setup, run)`` with ``run(setup())`` timed and the
#: setup (building an estimator, say) outside the timing.
Case = Callable[[], object] | tuple[Callable[[], Any], Callable[[Any], object]]


def time_calls(cases: Mapping[str, Case], reps: int, *, warmup: bool = True,
               progress: Callable[[str], None] | None = None) -> dict[str, dict[str, Any]]:
    """Median CPU and wall seconds of each case over ``reps`` repetitions, interleaved so that a
    change of load on a shared machine affects all cases alike, after one untimed call of each
    (imports, page-in of code and data) unless ``warmup`` is False. Returns, per key of
    ``cases``: ``cpu_s``, ``wall_s`` (medians) and ``raw_cpu_s``, ``raw_wall_s`` (every
    repetition). CPU time is the figure to trust on a shared machine."""
    def run(case: Case) -> tuple[float, float]:
        if isinstance(case, tuple):
            setup, call = case
            arg = setup()
            w0, c0 = time.perf_counter(), time.process_time()
            call(arg)
        else:
            w0, c0 = time.perf_counter(), time.process_time()
            case()
        return time.process_time() - c0, time.perf_counter() - w0

    if warmup:
        for case in cases.values():
            run(case)
    times: dict[str, dict[str, list[float]]] = {k: {"cpu": [], "wall": []} for k in cases}
    for rep in range(reps):
        if progress:
            progress(f"repetition {rep + 1}/{reps}")
        for key, case in cases.items():
            cpu, wall = run(case)
            times[key]["cpu"].append(cpu)
            times[key]["wall"].append(wall)
    return {k: {"cpu_s": statistics.median(v["cpu"]), "wall_s": statistics.median(v["wall"]),
                "raw_cpu_s": v["cpu"], "raw_wall_s": v["wall"]} for k, v in times.items()}


def pin_one_core(cpu: int | None = None) -> int:
    """Pins the process to one core (``cpu``, default the first allowed) where the platform can;
    returns the core."""
    allowed = sorted(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else [0]
    core = allowed[0] if cpu is None else cpu
    if hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, {core})
    return core


def measure(names: Sequence[str], dims: Sequence[bool], samples: int, reps: int,
            progress: Callable[[str], None] | None = None,
            stream_samples: int = STREAM_SAMPLES) -> dict[str, dict[str, Any]]:
    """Median CPU and wall seconds of each (algorithm, 9D/6D) case (:func:`time_calls`); keys
    ``"vqf 9D"`` etc., and ``"vqf-stream 9D"`` etc. for the algorithms of ``STREAMING`` fed
    sample by sample on ``stream_samples`` samples (0: no streaming cases). Each case records its
    sample count."""
    full = synthetic_trial(samples)
    cases: dict[str, Callable[[], object]] = {}
    counts: dict[str, int] = {}
    for name in names:
        n = min(samples, SLOW_SAMPLES.get(name, samples))
        tr = full if n == samples else _truncate(full, n)
        runner = algorithms.ALGORITHMS[name].runner
        for nine_d in dims:
            key = f"{name} {'9D' if nine_d else '6D'}"
            cases[key] = lambda r=runner, t=tr, d=nine_d: r(t, d, {})
            counts[key] = n
    n = min(samples, stream_samples)
    streamed = [name for name in names if name in STREAMING] if n > 0 else []
    tr = _truncate(full, n) if streamed else full
    for name in streamed:
        for nine_d in dims:
            key = f"{name}-stream {'9D' if nine_d else '6D'}"
            cases[key] = lambda r=STREAMING[name], d=nine_d: r(tr, d)
            counts[key] = n
    out = {}
    for key, t in time_calls(cases, reps, progress=progress).items():
        n, cpu, wall = counts[key], t["cpu_s"], t["wall_s"]
        out[key] = {"samples": n, "cpu_s": cpu, "wall_s": wall, "samples_per_s_cpu": n / cpu,
                    "samples_per_s_wall": n / wall, "raw_cpu_s": t["raw_cpu_s"]}
    return out


def speed_table(results: dict[str, dict[str, Any]]) -> dict[str, dict[str, Any]]:
    """Adds to each case its ratio (CPU samples/s) to the fastest peer of the same dimension."""
    out = {k: dict(v) for k, v in results.items()}
    for dim in ("9D", "6D"):
        peers = [k for k in out if k.endswith(dim) and k.split()[0] in algorithms.PEERS]
        if not peers:
            continue
        best = max(peers, key=lambda k: out[k]["samples_per_s_cpu"])
        for k in out:
            if k.endswith(dim):
                out[k]["fastest_peer"] = best
                out[k]["ratio_to_fastest_peer"] = out[k]["samples_per_s_cpu"] / out[best]["samples_per_s_cpu"]
    return out


def machine_info(names: Sequence[str]) -> dict[str, Any]:
    """CPU model, core affinity, load, and the versions of what was timed."""
    cpu = "unknown"
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    versions = {n: algorithms.version(n) for n in names}
    return {"cpu": cpu, "logical_cpus": os.cpu_count(), "pinned_to": sorted(os.sched_getaffinity(0)),
            "load_average": os.getloadavg(), "python": platform.python_version(), "numpy": np.__version__,
            "platform": platform.platform(), "versions": versions}
