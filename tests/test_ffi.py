"""The C interface (crates/ffi) as firmware uses it: the static library built without std and
without an allocator, its generated header, and the C example compiled with the system C
compiler, replaying a simulated car drive sample by sample as the Python estimators do."""

from __future__ import annotations

import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest

from mpo_ahrs import _core
from mpo_ahrs.estimate import ESTIMATORS
from mpo_ahrs.estimators import stream_order
from mpo_ahrs.sim import simulate

ROOT = Path(__file__).resolve().parents[1]
FFI = ROOT / "crates" / "ffi"
LIB = ROOT / "target" / "firmware" / "libmpo_ahrs.a"
STD_LIB = ROOT / "target" / "release" / "libmpo_ahrs.a"
DECLINATION = 0.05  # rad, to show the settings reach the filter


def build_replay(out_dir: Path, cargo_args: list[str], lib: Path, libs: list[str]) -> Path:
    """The C example, compiled with the system C compiler and linked against ``lib``."""
    cargo, gcc = shutil.which("cargo"), shutil.which("gcc")
    assert cargo and gcc, "the C interface test needs cargo and gcc"
    subprocess.run([cargo, "build", "--quiet", "-p", "mpo-ahrs-ffi", *cargo_args], cwd=ROOT, check=True, timeout=1800)
    exe = out_dir / "replay"
    subprocess.run([gcc, "-std=c99", "-Wall", "-Wextra", "-Werror", "-pedantic", "-I", str(FFI / "include"),
                    str(FFI / "examples" / "replay.c"), str(lib), *libs, "-o", str(exe)], check=True, timeout=300)
    return exe


@pytest.fixture(scope="module")
def replay(tmp_path_factory) -> Path:
    """Linked against the static library without std or allocator."""
    return build_replay(tmp_path_factory.mktemp("ffi"), ["--profile", "firmware"], LIB, ["-lm"])


@pytest.fixture(scope="module")
def replay_std(tmp_path_factory) -> Path:
    """Linked against the static library with std (and the MPOs), which needs the platform's
    threads and dynamic loader libraries."""
    return build_replay(tmp_path_factory.mktemp("ffi_std"), ["--release", "--features", "std"], STD_LIB,
                        ["-lgcc_s", "-lutil", "-lrt", "-lpthread", "-lm", "-ldl", "-lc"])


@pytest.fixture(scope="module")
def car_log():
    return simulate("car", 0, duration_s=60.0)


def write_events(log, path: Path) -> None:
    """The log as the example reads it: one event per line in the order the core's driver uses."""
    t = {k: log[k].t for k in ("imu", "mag", "gps")}
    data = {k: log[k].data for k in ("imu", "mag", "gps")}
    with path.open("w") as f:
        for kind, i in stream_order(t["imu"], t["mag"], t["gps"]):
            if kind == "output":
                f.write("out\n")
            else:
                f.write(",".join([kind, repr(float(t[kind][i]))] + [repr(float(x)) for x in data[kind][i]]) + "\n")


def test_static_library_needs_no_std(replay: Path) -> None:
    """The archive links into a C program with libc and libm only, and exports the header's calls."""
    header = (FFI / "include" / "mpo_ahrs.h").read_text()
    symbols = subprocess.run(["nm", "-g", "--defined-only", str(LIB)], capture_output=True, text=True, check=True).stdout
    for call in ("mpo_ahrs_init", "mpo_ahrs_update_imu", "mpo_ahrs_update_imu_dt", "mpo_ahrs_update_mag",
                 "mpo_ahrs_update_gps", "mpo_ahrs_output", "mpo_ahrs_reset", "mpo_ahrs_set_heading",
                 "mpo_ahrs_get_state", "mpo_ahrs_set_state", "mpo_ahrs_settings_default", "mpo_ahrs_release"):
        assert f" {call}(" in header, call
        assert f" T {call}\n" in symbols, call
    # No std: nothing of Rust's standard library (its allocator, threads, I/O) is in the archive.
    assert "__rust_alloc" not in symbols and "std::" not in subprocess.run(
        ["nm", "-C", str(LIB)], capture_output=True, text=True, check=True).stdout


def run_and_compare(exe: Path, log, tmp_path: Path, name: str, extra: list[str]) -> str:
    """Runs the example on ``log`` with the car preset and compares every row with Python's."""
    events, rows = tmp_path / "events.csv", tmp_path / "out.csv"
    write_events(log, events)
    done = subprocess.run([str(exe), name, "car", repr(DECLINATION), str(events), str(rows), *extra],
                          capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr
    c = np.loadtxt(rows, delimiter=",")
    n = len(log["imu"].t)
    assert c.shape == (n, 14)
    est = ESTIMATORS[name](check_units=False, **_core.vehicle_preset("car", name), declination=DECLINATION)
    imu, mag, gps = log["imu"], log["mag"], log["gps"]
    py = est.process(imu.t, imu.data, mag.t, mag.data, gps.t, gps.data)
    expected = np.hstack([py["quat"], py["euler"], py["gyro_bias"], py["sigma"]])
    worst = np.max(np.abs(c[:, :13] - expected))
    print(f"{name}: C against Python, largest difference {worst:.3g}")
    assert worst <= 1e-12, f"C against Python: {worst:.3g}"
    assert np.array_equal(c[:, 13].astype(np.uint32), py["flags"])
    # The drive used every sensor, so the comparison covers every update.
    for flag in ("ACCEL_USED", "MAG_USED", "COURSE_USED", "GPS_ACCEL_USED"):
        assert np.any(py["flags"] & _core.FLAGS[flag]), flag
    return done.stdout


@pytest.mark.parametrize("name", ["ekf", "eskf"])
def test_c_example_matches_python(replay: Path, car_log, tmp_path: Path, name: str) -> None:
    n = len(car_log["imu"].t)
    out = run_and_compare(replay, car_log, tmp_path, name, [str(n // 2)])
    # The state copied at the middle continued bit for bit in the second estimator.
    assert f"state round trip: {n - n // 2 - 1} rows compared, 0 differ" in out


@pytest.mark.parametrize("name", ["mpo", "esmpo"])
def test_c_example_runs_the_mpos_with_std(replay: Path, replay_std: Path, car_log, tmp_path: Path, name: str) -> None:
    run_and_compare(replay_std, car_log, tmp_path, name, [])
    # Without std the MPOs are not in the library, and the example says so.
    events = tmp_path / "events.csv"
    done = subprocess.run([str(replay), name, "car", "0", str(events), str(tmp_path / "x.csv")],
                          capture_output=True, text=True, timeout=60)
    assert done.returncode == 2 and f"estimator {name} is not in this build" in done.stderr


def test_c_example_reports_a_bad_sample(replay: Path, tmp_path: Path) -> None:
    events = tmp_path / "events.csv"
    events.write_text("imu,0.0,0,0,0,0,0,-9.8\nout\nimu,0.0,0,0,0,0,0,-9.8\nout\n")
    done = subprocess.run([str(replay), "ekf", "car", "0", str(events), str(tmp_path / "out.csv")],
                          capture_output=True, text=True, timeout=60)
    assert done.returncode == 1
    assert "line 3" in done.stderr and "imu: time 0 s does not increase (previous 0 s)" in done.stderr
    done = subprocess.run([str(replay), "ekf", "boat", "0", str(events), str(tmp_path / "out.csv")],
                          capture_output=True, text=True, timeout=60)
    assert done.returncode == 2 and "unknown preset boat" in done.stderr


def test_c_steering_calls_and_errors(replay: Path, tmp_path: Path) -> None:
    """tests/c/steering.c: set heading, reset, state between kinds, refused samples and settings."""
    exe = tmp_path / "steering"
    subprocess.run(["gcc", "-std=c99", "-Wall", "-Wextra", "-Werror", "-pedantic", "-I", str(FFI / "include"),
                    str(ROOT / "tests" / "c" / "steering.c"), str(LIB), "-lm", "-o", str(exe)], check=True, timeout=300)
    done = subprocess.run([str(exe)], capture_output=True, text=True, timeout=60)
    assert done.returncode == 0 and "all checks passed" in done.stdout, done.stdout + done.stderr
