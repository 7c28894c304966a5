"""The C interface (crates/ffi) as firmware uses it: the static library built without std and
without an allocator, its generated header (the committed one equal to what the build
generates), and the C example compiled with the system C compiler, replaying recorded logs
sample by sample with each vehicle preset as the Python estimators do."""

from __future__ import annotations

import shutil
import re
import subprocess
from pathlib import Path

import numpy as np
import pytest

from mpo_ahrs import _core
from mpo_ahrs.estimate import make_estimator
from mpo_ahrs.estimators import event_lines
from mpo_ahrs.readers import read_thor, read_ulog, read_xio_csv
from mpo_ahrs.sim import simulate

ROOT = Path(__file__).resolve().parents[1]
FFI = ROOT / "crates" / "ffi"
LIB = ROOT / "target" / "firmware" / "libmpo_ahrs.a"
STD_LIB = ROOT / "target" / "release" / "libmpo_ahrs.a"
DATA = Path(__import__("os").environ.get("MPO_AHRS_SHARED", ROOT.parent / "shared")) / "data"
# The single-precision library in a target directory of its own (the f64 one's stays in place).
F32_TARGET = ROOT / "target" / "f32"
F32_LIB = F32_TARGET / "firmware" / "libmpo_ahrs.a"
DECLINATION = 0.05  # rad, to show the settings reach the filter
STREAMS = ("imu", "mag", "gps")


def build_replay(out_dir: Path, cargo_args: list[str], lib: Path, libs: list[str], cflags: tuple[str, ...] = ()) -> Path:
    """The C example, compiled with the system C compiler (and ``cflags``) and linked against ``lib``."""
    cargo, gcc = shutil.which("cargo"), shutil.which("gcc")
    assert cargo and gcc, "the C interface test needs cargo and gcc"
    subprocess.run([cargo, "build", "--quiet", "-p", "mpo-ahrs-ffi", *cargo_args], cwd=ROOT, check=True, timeout=1800)
    exe = out_dir / "replay"
    subprocess.run([gcc, "-std=c99", "-Wall", "-Wextra", "-Werror", "-pedantic", *cflags, "-I", str(FFI / "include"),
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
def replay_f32(tmp_path_factory) -> Path:
    """Linked against the single-precision static library (no std, no allocator)."""
    return build_replay(tmp_path_factory.mktemp("ffi_f32"),
                        ["--profile", "firmware", "--features", "f32", "--target-dir", str(F32_TARGET)],
                        F32_LIB, ["-lm"], ("-DMPO_AHRS_F32",))


@pytest.fixture(scope="module")
def car_log():
    return simulate("car", 0, duration_s=60.0)


def streams(log) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray]]:
    """Times and rows of each stream, empty where the log has none."""
    width = {"imu": 6, "mag": 3, "gps": 6}
    t = {k: log[k].t if k in log else np.zeros(0) for k in STREAMS}
    data = {k: log[k].data if k in log else np.zeros((0, width[k])) for k in STREAMS}
    return t, data


def write_events(log, path: Path) -> None:
    """The log as the example reads it: one event per line in the order the core's driver uses."""
    with path.open("w") as f:
        f.writelines(event_lines(log))


@pytest.mark.parametrize("library", ["replay", "replay_std"])
def test_committed_header_is_the_generated_one(library: str, request) -> None:
    """The build writes the header it generates beside the library (build.rs); the committed one
    must equal it, or a change of the library or of the core's settings was not regenerated."""
    request.getfixturevalue(library)  # builds the library
    generated = (LIB if library == "replay" else STD_LIB).parent / "mpo_ahrs.h"
    committed = FFI / "include" / "mpo_ahrs.h"
    assert generated.read_text() == committed.read_text(), (
        f"{committed.relative_to(ROOT)} is not what the build generates: cp {generated.relative_to(ROOT)} "
        f"{committed.relative_to(ROOT)}")


def test_static_library_needs_no_std(replay: Path) -> None:
    """The archive links into a C program with libc and libm only, and exports the header's calls."""
    header = (FFI / "include" / "mpo_ahrs.h").read_text()
    symbols = subprocess.run(["nm", "-g", "--defined-only", str(LIB)], capture_output=True, text=True, check=True).stdout
    for call in ("mpo_ahrs_init", "mpo_ahrs_update_imu", "mpo_ahrs_update_imu_dt", "mpo_ahrs_update_mag",
                 "mpo_ahrs_update_gps", "mpo_ahrs_output", "mpo_ahrs_reset", "mpo_ahrs_set_heading",
                 "mpo_ahrs_get_state", "mpo_ahrs_set_state", "mpo_ahrs_state_release", "mpo_ahrs_settings_default",
                 "mpo_ahrs_settings_aiding", "mpo_ahrs_settings_noise", "mpo_ahrs_release"):
        assert re.search(rf"[ *]{call}\(", header), call
        assert f" T {call}\n" in symbols, call
    # No std: nothing of Rust's standard library (its allocator, threads, I/O) is in the archive.
    assert "__rust_alloc" not in symbols and "std::" not in subprocess.run(
        ["nm", "-C", str(LIB)], capture_output=True, text=True, check=True).stdout


def run_example(exe: Path, log, tmp_path: Path, name: str, preset: str, extra: list[str]) -> tuple[np.ndarray, dict, str]:
    """Runs the example on ``log`` with ``preset``: its rows, the output of the Python estimator
    made for that vehicle (``make_estimator`` with the log's vehicle, as the command line makes
    it) and the example's standard output."""
    events, rows = tmp_path / "events.csv", tmp_path / "out.csv"
    write_events(log, events)
    done = subprocess.run([str(exe), name, preset, repr(DECLINATION), str(events), str(rows), *extra],
                          capture_output=True, text=True, timeout=900)
    assert done.returncode == 0, done.stderr
    c = np.loadtxt(rows, delimiter=",")
    assert c.shape == (len(log["imu"].t), 14)
    est = make_estimator(name, {"vehicle": preset}, {"declination": DECLINATION}, check_units=False)
    t, data = streams(log)
    return c, est.process(t["imu"], data["imu"], t["mag"], data["mag"], t["gps"], data["gps"]), done.stdout


def run_and_compare(exe: Path, log, tmp_path: Path, name: str, preset: str, used: tuple[str, ...]) -> str:
    """Runs the example on ``log`` with ``preset`` and compares every row with the Python
    estimator's; checks the state copied at the middle continued bit for bit, and that the run
    used the updates flagged ``used``."""
    n = len(log["imu"].t)
    c, py, stdout = run_example(exe, log, tmp_path, name, preset, [str(n // 2)])
    expected = np.hstack([py["quat"], py["euler"], py["gyro_bias"], py["sigma"]])
    worst = np.max(np.abs(c[:, :13] - expected))
    print(f"{name} {preset}: C against Python, largest difference {worst:.3g}")
    assert worst <= 1e-12, f"C against Python: {worst:.3g}"
    assert np.array_equal(c[:, 13].astype(np.uint32), py["flags"])
    for flag in used:
        assert np.any(py["flags"] & _core.FLAGS[flag]), flag
    # The state copied at the middle continued bit for bit in the second estimator.
    assert f"state round trip: {n - n // 2 - 1} rows compared, 0 differ" in stdout
    return stdout


#: Recorded logs, each with the preset of its vehicle, and the updates each run must use (so that
#: the comparison covers them).
CAR_USES = ("ACCEL_USED", "MAG_USED", "COURSE_USED", "GPS_ACCEL_USED")
PRESET_LOGS = {
    "car": (lambda: simulate("car", 0, duration_s=60.0), CAR_USES),
    # The UMN Thor flight, taxi, take-off and landing included.
    "aircraft": (lambda: read_thor(DATA / "umn_thor" / "thor_flight75.mat"),
                 ("MAG_USED", "GPS_ACCEL_USED")),
    "multicopter": (lambda: read_ulog(DATA / "px4" / "sitl_with_groundtruth.ulg"), ("ACCEL_USED", "MAG_USED")),
    "handheld": (lambda: read_xio_csv(DATA / "xio_fusion" / "sensor_data.csv"), ("ACCEL_USED", "MAG_USED")),
}


@pytest.fixture(scope="module", params=list(PRESET_LOGS))
def preset_log(request):
    make, used = PRESET_LOGS[request.param]
    return request.param, make(), used


@pytest.mark.parametrize("name", ["ekf", "eskf"])
def test_c_example_matches_python(replay: Path, preset_log, tmp_path: Path, name: str) -> None:
    preset, log, used = preset_log
    run_and_compare(replay, log, tmp_path, name, preset, used)


@pytest.mark.parametrize("preset", ["car", "aircraft"])
@pytest.mark.parametrize("name", ["mpo", "esmpo"])
def test_c_example_runs_the_mpos_with_std(replay: Path, replay_std: Path, tmp_path: Path, name: str, preset: str) -> None:
    make, used = PRESET_LOGS[preset]
    # The MPOs' state holds their gain design: it too continues bit for bit.
    run_and_compare(replay_std, make(), tmp_path, name, preset, used)
    # Without std the MPOs are not in the library, and the example says so.
    events = tmp_path / "events.csv"
    done = subprocess.run([str(replay), name, "car", "0", str(events), str(tmp_path / "x.csv")],
                          capture_output=True, text=True, timeout=60)
    assert done.returncode == 2 and f"estimator {name} is not in this build" in done.stderr


# The single-precision library against Python's double precision on the 60 s car drive: the
# largest differences measured over the run are 1.1e-5 rad (EKF) and 4.1e-6 rad (ESKF) in
# attitude, 3.3e-7 and 4.9e-8 rad/s in gyro bias, with every row's flags equal; the bounds
# leave a factor of about ten.
F32_ATTITUDE_TOL = 1e-4  # rad
F32_BIAS_TOL = 3e-6  # rad/s


@pytest.mark.parametrize("name", ["ekf", "eskf"])
def test_f32_c_example_matches_python_within_tolerance(replay_f32: Path, car_log, tmp_path: Path, name: str) -> None:
    c, py, _ = run_example(replay_f32, car_log, tmp_path, name, "car", [])
    # Attitude: the angle between the two quaternions (independent of the Euler angles' wrap).
    dot = np.abs(np.sum(c[:, :4] * py["quat"], axis=1)) / np.linalg.norm(c[:, :4], axis=1)
    angle = 2.0 * np.arccos(np.clip(dot, -1.0, 1.0))
    bias = np.max(np.abs(c[:, 7:10] - py["gyro_bias"]))
    same_flags = np.mean(c[:, 13].astype(np.uint32) == py["flags"])
    print(f"{name} f32: attitude difference max {angle.max():.3g} rad, mean {angle.mean():.3g} rad; "
          f"bias {bias:.3g} rad/s; flags equal on {same_flags:.4f} of the rows")
    assert angle.max() <= F32_ATTITUDE_TOL and bias <= F32_BIAS_TOL
    # Single precision changes the numbers, not the decisions: gates and monitors mostly agree.
    assert same_flags >= 0.99
    # Not the double-precision library by mistake: the differences are those of f32 rounding.
    assert angle.max() > 1e-9


def test_f32_library_refuses_a_double_program(replay_f32: Path, tmp_path: Path) -> None:
    """A program compiled without MPO_AHRS_F32 against the single-precision library stops at once."""
    exe = build_replay(tmp_path, ["--profile", "firmware", "--features", "f32", "--target-dir", str(F32_TARGET)],
                       F32_LIB, ["-lm"])
    done = subprocess.run([str(exe), "ekf", "car", "0", str(tmp_path / "none.csv"), str(tmp_path / "x.csv")],
                          capture_output=True, text=True, timeout=60)
    assert done.returncode == 2 and "the library's reals have 4 bytes, this program's 8" in done.stderr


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
