"""The CSV and HDF5 log formats, chunked streaming and format dispatch."""

from __future__ import annotations

import json
import math
import os
import sys
import time
import tracemalloc
import types
from pathlib import Path

import h5py
import numpy as np
import pytest

from mpo_ahrs.io import (
    SUPPORTED_FORMATS,
    LogWriter,
    detect_format,
    iter_chunks,
    iter_log_chunks,
    read_log,
    write_log,
)
from mpo_ahrs.io import _table, csvlog
from mpo_ahrs.log import STREAMS, LogError, SensorLog

FORMATS = ["csv", "h5"]
G0 = 9.80665  # standard gravity, m/s^2 per g


def unit_quats(rng: np.random.Generator, n: int) -> np.ndarray:
    q = rng.normal(size=(n, 4))
    return q / np.linalg.norm(q, axis=1, keepdims=True)


def multirate_log(seed: int = 0, seconds: float = 6.0) -> SensorLog:
    """Every stream kind at its own rate, with full-precision values; some timestamps coincide.

    IMU 100 Hz, ref at the IMU times (shared rows in CSV), mag 50 Hz offset by 3 ms, GPS 5 Hz at
    times that are multiples of 0.2 s (some equal to IMU times, most not, in floating point), est
    33 Hz.
    """
    rng = np.random.default_rng(seed)
    log = SensorLog(meta={"vehicle": "car", "declination_deg": 2.25, "source": "test ✓"})
    t = np.arange(int(seconds * 100)) * 0.01
    n = len(t)
    log.add(
        "imu",
        t,
        np.hstack([rng.normal(0, 0.3, (n, 3)), rng.normal(0, 0.5, (n, 3)) + [0.0, 0.0, -G0]]),
    )
    log.add("ref", t.copy(), unit_quats(rng, n))
    tm = np.arange(int(seconds * 50)) / 50.0 + 0.003
    log.add("mag", tm, rng.normal(0, 2.0, (len(tm), 3)) + [20.0, -1.0, 44.0])
    tg = np.arange(int(seconds * 5)) * 0.2
    lla = np.column_stack(
        [
            47.3 + rng.normal(0, 1e-4, len(tg)),
            8.5 + rng.normal(0, 1e-4, len(tg)),
            500.0 + rng.normal(0, 3, len(tg)),
        ]
    )
    log.add("gps", tg, np.hstack([lla, rng.normal(0, 10, (len(tg), 3))]))
    te = np.arange(int(seconds * 33)) / 33.0 + 1e-4
    log.add("est", te, np.hstack([unit_quats(rng, len(te)), rng.normal(0, 1e-3, (len(te), 3))]))
    return log


def assert_bit_identical(a: SensorLog, b: SensorLog) -> None:
    assert set(a.streams) == set(b.streams)
    for kind in a.streams:
        for x, y in ((a[kind].t, b[kind].t), (a[kind].data, b[kind].data)):
            assert x.shape == y.shape and x.dtype == y.dtype == np.float64
            assert np.array_equal(x.view(np.uint64), y.view(np.uint64)), kind


def concat(chunks: list[SensorLog]) -> SensorLog:
    out = SensorLog(meta=chunks[0].meta)
    for kind in chunks[0].streams:
        out.add(
            kind,
            np.concatenate([c[kind].t for c in chunks]),
            np.concatenate([c[kind].data for c in chunks]),
        )
    return out


def write_text(path: Path, text: str) -> Path:
    path.write_text(text, encoding="utf-8")
    return path


def raises(match_all: list[str], func, *args, **kwargs) -> str:
    with pytest.raises(LogError) as info:
        func(*args, **kwargs)
    message = str(info.value)
    for part in match_all:
        assert part in message, f"{part!r} not in: {message}"
    return message


# --- round trips --------------------------------------------------------------------------------


@pytest.mark.parametrize("fmt", FORMATS)
def test_round_trip_is_exact(tmp_path, fmt):
    log = multirate_log()
    path = tmp_path / f"run.{fmt}"
    write_log(log, path)
    back = read_log(path)
    assert_bit_identical(back, log)
    assert back.meta == log.meta


@pytest.mark.parametrize("fmt", FORMATS)
def test_round_trip_of_arbitrary_finite_bit_patterns(tmp_path, fmt):
    """Subnormals, -0.0, huge and tiny values: exact too (validation off: they are not physical)."""
    rng = np.random.default_rng(3)
    bits = rng.integers(0, 2**64, size=(500, 6), dtype=np.uint64, endpoint=False)
    data = bits.view(np.float64)
    data[~np.isfinite(data)] = -0.0
    data[:5, 0] = [5e-324, -2.2250738585072014e-308, 1.7976931348623157e308, 0.1, 1 / 3]
    t = np.sort(rng.uniform(-1e6, 1e6, 500))
    assert len(np.unique(t)) == 500
    log = SensorLog().add("gps", t, data)
    write_log(log, tmp_path / f"odd.{fmt}")
    assert_bit_identical(read_log(tmp_path / f"odd.{fmt}", validate=False), log)


@pytest.mark.parametrize("fmt", FORMATS)
def test_log_without_imu_needs_required_empty(tmp_path, fmt):
    log = multirate_log()
    output = SensorLog({k: log[k] for k in ("est", "ref")}, {"estimator": "ekf"})
    path = tmp_path / f"est.{fmt}"
    write_log(output, path)
    raises(["required stream 'imu' is missing", "required=()"], read_log, path)
    raises(["required stream 'imu' is missing"], lambda: list(iter_chunks(path, 100)))
    assert_bit_identical(read_log(path, required=()), output)
    assert_bit_identical(concat(list(iter_log_chunks(path, 100, required=()))), output)


def test_long_meta_comment_is_detected_and_read(tmp_path):
    log = multirate_log()
    log.meta["notes"] = "x" * 20_000  # longer than the format sniffer's bounded reads
    write_log(log, tmp_path / "notes.csv")
    assert detect_format(tmp_path / "notes.csv") == "csv"
    assert read_log(tmp_path / "notes.csv").meta == log.meta


@pytest.mark.parametrize("fmt", FORMATS)
def test_empty_streams_round_trip(tmp_path, fmt):
    log = multirate_log()
    log.add("est", np.empty(0), np.empty((0, 7)))
    write_log(log, tmp_path / f"r.{fmt}")
    back = read_log(tmp_path / f"r.{fmt}")
    assert len(back["est"]) == 0
    assert_bit_identical(back, log)


def test_csv_layout(tmp_path):
    log = multirate_log()
    path = tmp_path / "run.csv"
    write_log(log, path)
    lines = path.read_text(encoding="utf-8").splitlines()
    assert lines[0].startswith("# meta: ") and json.loads(lines[0][8:]) == log.meta
    kinds = [k for k in STREAMS if k in log]  # the writer's order: that of STREAMS
    header = ["time [s]"] + [f"{n} [{u}]" for k in kinds for n, u in STREAMS[k]]
    assert lines[1] == ",".join(header)
    assert lines[1].startswith(
        "time [s],gyro_x [rad/s],gyro_y [rad/s],gyro_z [rad/s],accel_x [m/s^2]"
    )
    union = np.unique(np.concatenate([s.t for s in log.streams.values()]))
    rows = [line.split(",") for line in lines[2:]]
    assert len(rows) == len(union)
    assert [float(r[0]) for r in rows] == union.tolist()
    # Each row holds exactly the streams that have a sample at its time, the others are empty.
    start = 1
    for kind in kinds:
        k = len(STREAMS[kind])
        times = set(log[kind].t.tolist())
        for r in rows:
            cells = r[start : start + k]
            expected_filled = float(r[0]) in times
            assert [c != "" for c in cells] == [expected_filled] * k
        start += k


@pytest.mark.parametrize("fmt", FORMATS)
def test_hdf5_layout_and_writer_appends_equal_whole_write(tmp_path, fmt):
    log = multirate_log()
    whole = tmp_path / f"whole.{fmt}"
    write_log(log, whole)
    pieces = tmp_path / f"pieces.{fmt}"
    with LogWriter(pieces, list(log.streams), log.meta) as writer:
        for chunk in iter_log_chunks(whole, 173):
            writer.append(chunk)
    if fmt == "csv":
        assert pieces.read_bytes() == whole.read_bytes()
    else:
        assert_bit_identical(read_log(pieces), log)
        with h5py.File(pieces) as f:
            assert f.attrs["format"] == "mpo-ahrs-log" and f.attrs["version"] == 1
            assert json.loads(f.attrs["meta"]) == log.meta
            assert set(f) == set(log.streams)
            for kind, cols in STREAMS.items():
                if kind in f:
                    t, data = f[kind]["t"], f[kind]["data"]
                    assert t.dtype == data.dtype == np.float64
                    assert t.chunks and data.chunks and t.maxshape == (None,)
                    assert data.maxshape == (None, len(cols))
                    assert list(data.attrs["columns"]) == [n for n, _ in cols]
                    assert list(data.attrs["units"]) == [u for _, u in cols]


# --- CSV: units, meta, malformed input ----------------------------------------------------------


def test_csv_converts_common_units(tmp_path):
    text = (
        "# vehicle: flight\n# declination_deg: -3.5\n"
        "time [s],gyro_x [deg/s],gyro_y [deg/s],gyro_z [rad/s],accel_x [g],accel_y [g],"
        "accel_z [m/s^2],mag_x [gauss],mag_y [mG],mag_z [nT],lat [rad],lon [rad],alt [m],"
        "vel_n [m/s],vel_e [m/s],vel_d [m/s]\n"
        "0.0,90,-45.5,0.1,1,-0.02,-9.8,0.2,-15,43000,0.8,0.15,12.5,1,2,3\n"
        "0.01,180,1,0.2,0.5,0.0,-9.7,,,,,,,,,\n"
    )
    log = read_log(write_text(tmp_path / "units.csv", text))
    assert log.meta == {"vehicle": "flight", "declination_deg": -3.5}
    np.testing.assert_allclose(
        log.gyro,
        [[np.deg2rad(90), np.deg2rad(-45.5), 0.1], [np.deg2rad(180), np.deg2rad(1), 0.2]],
        rtol=1e-15,
    )
    np.testing.assert_allclose(
        log.accel, [[G0, -0.02 * G0, -9.8], [0.5 * G0, 0.0, -9.7]], rtol=1e-15
    )
    np.testing.assert_allclose(log["mag"].data, [[20.0, -1.5, 43.0]], rtol=1e-15)  # 1 G = 100 uT
    np.testing.assert_allclose(log["gps"].data[0, :2], np.rad2deg([0.8, 0.15]), rtol=1e-15)
    assert log["gps"].data[0, 2:].tolist() == [12.5, 1.0, 2.0, 3.0]
    assert log["mag"].t.tolist() == [0.0] and log["imu"].t.tolist() == [0.0, 0.01]


def test_csv_accepts_columns_in_any_order(tmp_path):
    text = (
        "time [s],accel_z [m/s^2],gyro_z [rad/s],accel_x [m/s^2],gyro_y [rad/s],"
        "accel_y [m/s^2],gyro_x [rad/s]\n0,-9.8,3,1,2,0.5,1.5\n"
    )
    log = read_log(write_text(tmp_path / "perm.csv", text))
    assert log["imu"].data.tolist() == [[1.5, 2.0, 3.0, 1.0, 0.5, -9.8]]


IMU_HEADER = (
    "time [s],gyro_x [rad/s],gyro_y [rad/s],gyro_z [rad/s],accel_x [m/s^2],accel_y [m/s^2],"
    "accel_z [m/s^2]"
)
ROW = "0.01,0.1,0.2,0.3,0,0,-9.8"


@pytest.mark.parametrize(
    "text,expected",
    [
        (
            "time [s],gyro_x [furlong/s],gyro_y [rad/s]\n",
            ["bad.csv line 1", "'gyro_x [furlong/s]'", "'furlong/s'", "rad/s, deg/s"],
        ),
        ("time [s],temp [C]\n", ["bad.csv line 1", "unknown column 'temp [C]'"]),
        ("time [s],gyro_x\n", ["bad.csv line 1", "'gyro_x' has no unit", "gyro_x [rad/s]"]),
        (
            "time [s],gyro_x [rad/s],gyro_y [rad/s],accel_x [m/s^2],accel_y [m/s^2],"
            "accel_z [m/s^2]\n",
            ["bad.csv line 1", "stream 'imu' lacks the columns gyro_z"],
        ),
        (
            "time [s],mag_x [uT],mag_x [uT],mag_y [uT],mag_z [uT]\n",
            ["line 1", "'mag_x' appears twice"],
        ),
        (
            f"{IMU_HEADER}\n{ROW}\n0.02,0.1,0.2,0.3,0,,-9.8\n",
            ["bad.csv line 3, column 'accel_y [m/s^2]'", "stream 'imu' is incomplete"],
        ),
        (
            f"{IMU_HEADER}\n{ROW}\n0.02,0.1,0.2,0.3,0,-9.8\n",
            ["bad.csv line 3: 6 fields, expected 7"],
        ),
        (
            f"{IMU_HEADER}\n{ROW}\n0.02,0.1,1.2.3,0.3,0,0,-9.8\n",
            ["bad.csv line 3, column 'gyro_y [rad/s]'", "cannot read '1.2.3' as a number"],
        ),
        (
            f"{IMU_HEADER}\n{ROW}\n,0.1,0.2,0.3,0,0,-9.8\n",
            ["bad.csv line 3, column 'time [s]'", "empty time"],
        ),
        (f"{IMU_HEADER}\n{ROW}\n0.02,,,,,,\n", ["bad.csv line 3", "no sample of any stream"]),
        (
            f"{IMU_HEADER}\n{ROW}\n# late comment\n",
            ["bad.csv line 3", "only allowed before the header"],
        ),
        (f"{IMU_HEADER}\n{ROW}\n\n0.03,0.1,0.2,0.3,0,0,-9.8\n", ["bad.csv line 3", "empty"]),
        (
            f"# meta: {{not json\n{IMU_HEADER}\n{ROW}\n",
            ["bad.csv line 1", "must be followed by JSON"],
        ),
        (f"# meta: [1, 2]\n{IMU_HEADER}\n{ROW}\n", ["bad.csv line 1", "JSON object"]),
        (
            f'# meta: {{"vehicle": "car"}}\n# vehicle: boat\n{IMU_HEADER}\n{ROW}\n',
            ["bad.csv line 2", "'vehicle'", "twice"],
        ),
        (f"#no colon\n{IMU_HEADER}\n{ROW}\n", ["bad.csv line 1", "'# key: value'"]),
        (f"{IMU_HEADER}\n", ["bad.csv", "header but no data rows"]),
        (
            "time [min],gyro_x [rad/s]\n0,1\n",
            ["bad.csv line 1", "'time [min]'", "unknown time unit 'min'", "s, ms, us"],
        ),
    ],
)
def test_malformed_csv_is_reported_with_line_and_column(tmp_path, text, expected):
    path = write_text(tmp_path / "bad.csv", text)
    raises(expected, read_log, path)
    raises(expected, lambda: list(iter_chunks(path, 2)))  # the chunked reader says the same


@pytest.mark.parametrize(
    "text,expected",
    [
        ("tijd [s],gyro_x [rad/s]\n0,1\n", ["h.csv line 1", "first column must be the time"]),
        ("# meta: {}\n", ["h.csv", "no header line"]),
    ],
)
def test_csv_without_our_header(tmp_path, no_foreign_reader, text, expected):
    path = write_text(tmp_path / "h.csv", text)
    raises(expected, csvlog.read_csv, path)  # read as our CSV: what is wrong with it
    raises(["h.csv: format not recognised"], read_log, path)  # dispatch: not ours


def test_csv_validation_errors_name_file_and_line(tmp_path):
    log = multirate_log()
    path = tmp_path / "run.csv"
    write_log(log, path)
    lines = path.read_text().splitlines(keepends=True)
    # Move the row of IMU sample 101 before that of sample 100: imu time goes backwards.
    rows = {float(line.split(",")[0]): i for i, line in enumerate(lines[2:], 2)}
    i100, i101 = rows[log["imu"].t[100]], rows[log["imu"].t[101]]
    lines[i100], lines[i101] = lines[i101], lines[i100]
    path.write_text("".join(lines))
    # Samples are numbered in file order: sample 100 is now the row of line i100 + 1.
    raises(
        [
            "run.csv: 2 problems",
            f"stream 'imu' sample 101 (line {i101 + 1}), column 'time [s]'",
            f"goes back before sample 100 (line {i100 + 1})",
            "stream 'ref' sample 101",
        ],
        read_log,
        path,
    )
    assert_bit_identical(  # validation off: read as written, nothing reordered
        SensorLog({"imu": read_log(path, validate=False)["imu"]}),
        SensorLog().add(
            "imu",
            log["imu"].t[np.r_[0:100, 101, 100, 102 : len(log["imu"])]],
            log["imu"].data[np.r_[0:100, 101, 100, 102 : len(log["imu"])]],
        ),
    )


def test_csv_nan_cell_is_reported(tmp_path):
    path = write_text(tmp_path / "nan.csv", f"{IMU_HEADER}\n{ROW}\n0.02,0.1,nan,0.3,0,0,-9.8\n")
    raises(
        ["nan.csv: stream 'imu' sample 1 (line 3), column 'gyro_y'", "non-finite"], read_log, path
    )


def test_csv_wrong_units_are_caught_by_validation(tmp_path):
    rows = "".join(f"{0.01 * i!r},0.1,0.2,40,0,0,-1\n" for i in range(50))  # deg/s and g as SI
    path = write_text(tmp_path / "units.csv", f"{IMU_HEADER}\n{rows}")
    raises(["units.csv: 2 problems", "line 2", "looks like g", "looks like deg/s"], read_log, path)


# --- dispatch and unreadable files --------------------------------------------------------------


def test_missing_empty_and_directory(tmp_path):
    raises(["nothere.csv: no such file"], read_log, tmp_path / "nothere.csv")
    raises(["empty.h5: the file is empty"], read_log, write_text(tmp_path / "empty.h5", ""))
    raises(["empty.csv: the file is empty"], read_log, write_text(tmp_path / "empty.csv", ""))
    raises(["not a file"], read_log, tmp_path)


def test_truncated_hdf5(tmp_path):
    path = tmp_path / "cut.h5"
    write_log(multirate_log(), path)
    os.truncate(path, path.stat().st_size * 2 // 3)
    raises(["cut.h5: cannot read the HDF5 file (truncated or corrupt?)"], read_log, path)
    raises(["cut.h5"], lambda: list(iter_chunks(path, 100)))


def test_non_hdf5_file_named_h5(tmp_path):
    raises(["fake.h5", "truncated or corrupt"], read_log, write_text(tmp_path / "fake.h5", "hello"))


def test_hdf5_structure_errors(tmp_path):
    path = tmp_path / "s.h5"
    write_log(multirate_log(), path)
    with h5py.File(path, "a") as f:
        f["mag/data"].attrs["units"] = ["uT", "uT", "nT"]
    raises(["s.h5: stream 'mag' (group /mag)", "'units'", "'nT'"], read_log, path)
    with h5py.File(path, "a") as f:
        f.create_group("baro")
    raises(["s.h5: unknown groups ['baro']"], read_log, path)
    with h5py.File(path, "a") as f:
        f.attrs["version"] = 2
    raises(["s.h5: format version 2 is not supported"], read_log, path)


@pytest.fixture
def no_foreign_reader(monkeypatch):
    monkeypatch.setitem(sys.modules, "mpo_ahrs.readers", None)  # makes the import fail


@pytest.fixture
def fake_foreign_reader(monkeypatch):
    """A stand-in for mpo_ahrs.readers (another developer's module): reads '*.fake' files."""
    module = types.ModuleType("mpo_ahrs.readers")
    calls = []

    def read_foreign(path):
        calls.append(Path(path))
        if Path(path).suffix != ".fake":
            raise LogError(f"{path}: not a known foreign format")
        return multirate_log(seed=int(Path(path).read_text()))

    module.read_foreign = read_foreign
    monkeypatch.setitem(sys.modules, "mpo_ahrs.readers", module)
    return calls


def test_foreign_files_without_reader(tmp_path, no_foreign_reader):
    xio = write_text(tmp_path / "sensor_data.csv", "Time (s),Gyroscope X (deg/s)\n0,0.1\n")
    broad = tmp_path / "trial.h5"
    with h5py.File(broad, "w") as f:
        f["imu_gyr"] = np.zeros((3, 3))
    for path in (xio, broad):
        assert detect_format(path) == "foreign"
        raises(
            [
                path.name,
                "format not recognised",
                f"Supported formats: {SUPPORTED_FORMATS}",
                "mpo-ahrs CSV",
                "format='mpo-ahrs-log'",
            ],
            read_log,
            path,
        )


def test_foreign_files_via_reader(tmp_path, fake_foreign_reader):
    path = write_text(tmp_path / "x.fake", "5")
    assert_bit_identical(read_log(path), multirate_log(seed=5))
    chunks = list(iter_log_chunks(path, 250))
    assert len(chunks) > 4 and all(sum(map(len, c.streams.values())) <= 250 for c in chunks)
    assert_bit_identical(concat(chunks), multirate_log(seed=5))
    raises(["x.fake: not an mpo-ahrs CSV or HDF5 log", "iter_log_chunks"], iter_chunks, path)
    other = write_text(tmp_path / "x.bin", "5")
    raises(
        ["x.bin: format not recognised", "not a known foreign format", "Supported formats"],
        read_log,
        other,
    )


def test_foreign_logs_are_validated(tmp_path, fake_foreign_reader, monkeypatch):
    bad = multirate_log()
    bad["imu"].data[:, 3:6] /= G0
    monkeypatch.setattr(sys.modules["mpo_ahrs.readers"], "read_foreign", lambda path: bad)
    path = write_text(tmp_path / "y.fake", "0")
    raises(["y.fake: stream 'imu'", "looks like g"], read_log, path)
    assert read_log(path, validate=False) is bad


def test_writer_errors(tmp_path):
    log = multirate_log()
    raises(["run.txt", "extension '.txt'"], write_log, log, tmp_path / "run.txt")
    raises(
        ["meta must be JSON-serialisable"], LogWriter, tmp_path / "m.h5", ["imu"], {"x": object()}
    )
    raises(
        ["k.csv: the chunk has a 'ref' stream", "kinds"],
        lambda: LogWriter(tmp_path / "k.csv", ["imu"], {}).append(log),
    )
    log["mag"].t[10] = log["mag"].t[9]
    raises(["cannot write stream 'mag'", "sample 10"], write_log, log, tmp_path / "dup.csv")


# --- chunked streaming ---------------------------------------------------------------------------


@pytest.mark.parametrize("fmt", FORMATS)
@pytest.mark.parametrize("max_samples", [1, 4, 97, 1000, 10**6])
def test_chunks_are_consecutive_time_windows(tmp_path, fmt, max_samples):
    log = multirate_log(seconds=1.5 if max_samples < 10 else 6.0)
    path = tmp_path / f"run.{fmt}"
    write_log(log, path)
    chunks = list(iter_chunks(path, max_samples))
    assert_bit_identical(concat(chunks), read_log(path))
    assert chunks[0].meta == log.meta and all(c.meta == {} for c in chunks[1:])
    previous_end = -math.inf
    for chunk in chunks:
        assert set(chunk.streams) == set(log.streams)
        times = np.concatenate([s.t for s in chunk.streams.values()])
        # Over the limit only when one timestamp alone holds more samples (IMU and ref share).
        assert len(times) <= max_samples or len(np.unique(times)) == 1
        assert len(times) > 0 and times.min() > previous_end  # windows do not overlap
        previous_end = times.max()


def _write_backwards(path: Path) -> None:
    """Two appends; the second chunk's IMU starts 0.5 s before the first one ended."""
    log = multirate_log()
    imu = log["imu"]
    with LogWriter(path, ["imu", "mag"], {}) as writer:
        writer.append(SensorLog({"imu": imu.slice(0, 300), "mag": log["mag"].slice(0, 150)}))
        late = imu.slice(250, 600)
        writer.append(SensorLog({"imu": late, "mag": log["mag"].slice(150, 300)}))


@pytest.mark.parametrize("fmt", FORMATS)
@pytest.mark.parametrize("max_samples", [50, 200, 10**6])
def test_validation_across_chunks(tmp_path, fmt, max_samples):
    path = tmp_path / f"back.{fmt}"
    _write_backwards(path)
    expected = ["back.", "stream 'imu' sample 300", "goes back before sample 299"]
    if fmt == "csv":  # the row of IMU sample 300 follows all 300 + 150 rows of the first append
        expected.append("(line 452)")
    raises(expected, lambda: list(iter_chunks(path, max_samples)))
    raises(expected, read_log, path)
    # Without validation every sample still comes exactly once, in file order.
    chunks = list(iter_chunks(path, max_samples, validate=False))
    assert_bit_identical(concat(chunks), read_log(path, validate=False))
    assert len(concat(chunks)["imu"]) == 650


def test_step_back_exactly_at_a_chunk_boundary(tmp_path):
    imu = multirate_log()["imu"]
    path = tmp_path / "edge.csv"
    with LogWriter(path, ["imu"], {}) as writer:
        writer.append(SensorLog({"imu": imu.slice(0, 300)}))
        writer.append(SensorLog({"imu": imu.slice(250, 400)}))  # back to t = 2.5 s
    chunks = iter_chunks(path, 300)  # CSV chunks are whole rows: the first ends at sample 299
    first = next(chunks)
    assert len(first["imu"]) == 300
    with pytest.raises(LogError) as info:
        next(chunks)
    assert "edge.csv: stream 'imu' sample 300 (line 302), column 'time [s]'" in str(info.value)
    assert "goes back before sample 299 (line 301)" in str(info.value)


def test_chunked_hdf5_memory_is_bounded_by_the_chunk(tmp_path):
    """2.2 million samples (123 MB of data) streamed in chunks of 200 000 samples."""
    path = tmp_path / "long.h5"
    rng = np.random.default_rng(7)
    piece = 500_000
    with LogWriter(path, ["imu", "mag"], {"source": "long"}) as writer:
        for k in range(4):
            t = (k * piece + np.arange(piece)) * 0.005
            imu = np.hstack(
                [rng.normal(0, 0.1, (piece, 3)), rng.normal(0, 0.1, (piece, 3)) - [0, 0, G0]]
            )
            tm = t[::10] + 0.001
            writer.append(
                SensorLog({}).add("imu", t, imu).add("mag", tm, rng.normal(30, 1, (len(tm), 3)))
            )
    del imu, t, tm
    total_bytes = 2_200_000 * 8 + 2_000_000 * 48 + 200_000 * 24
    chunk_samples = 200_000
    tracemalloc.start()
    try:
        count = n = 0
        for chunk in iter_chunks(path, chunk_samples):
            count += len(chunk["imu"]) + len(chunk["mag"])
            n += 1
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    assert count == 2_200_000 and n >= 2_200_000 // chunk_samples
    # A chunk is at most 200 000 x 56 bytes = 11 MB; heads, copies and validation a few times that.
    assert peak < 40e6 and peak < total_bytes / 3, peak


def test_chunked_csv_memory_is_bounded_by_the_chunk(tmp_path, monkeypatch):
    # Small parse blocks, so that the parser's constant buffer does not hide the chunk's share.
    monkeypatch.setattr(_table, "BLOCK_BYTES", 40_000)  # about 500 rows
    log = multirate_log(seconds=100.0)  # 10 000 IMU rows, ~25 000 samples
    path = tmp_path / "long.csv"
    write_log(log, path)
    peaks = {}
    for max_samples in (None, 1_000):
        tracemalloc.start()
        try:
            if max_samples is None:
                read_log(path)
            else:
                for _ in iter_chunks(path, max_samples):
                    pass
            peaks[max_samples] = tracemalloc.get_traced_memory()[1]
        finally:
            tracemalloc.stop()
    assert peaks[1_000] < peaks[None] / 3, peaks


def test_csv_reads_100k_rows_quickly(tmp_path):
    log = SensorLog().add(
        "imu",
        np.arange(100_000) * 0.01,
        np.random.default_rng(1).normal(0, 0.5, (100_000, 6)) + [0, 0, 0, 0, 0, -G0],
    )
    path = tmp_path / "big.csv"
    write_log(log, path)
    start = time.process_time()  # CPU time: robust to a loaded machine
    back = read_log(path)
    elapsed = time.process_time() - start
    assert len(back["imu"]) == 100_000
    assert elapsed < 5.0, f"{elapsed:.2f} s"
