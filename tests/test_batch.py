"""Many logs at once: estimate, compare and calibrate over a folder or glob, on the benchmark's
executor (this process, and a local Dask cluster of one worker), resumable from the cache."""

from __future__ import annotations

import json

import numpy as np
import pytest

from mpo_ahrs.batch import expand_logs, per_log_argv
from mpo_ahrs.cli import main
from mpo_ahrs.io import read_log, write_log
from mpo_ahrs.log import LogError
from mpo_ahrs.sim import simulate


@pytest.fixture(scope="module")
def fleet(tmp_path_factory):
    d = tmp_path_factory.mktemp("fleet")
    logs = d / "logs"
    logs.mkdir()
    for seed in (1, 2, 3):
        write_log(simulate("car", seed, duration_s=40.0, distortion=False), logs / f"drive{seed}.h5")
    (logs / "broken.csv").write_text("time [s],gyro_x [rad/s]\n0.0,abc\n")
    (logs / "notes.md").write_text("not a log")
    return logs


def test_expand_logs(fleet) -> None:
    names = [p.name for p in expand_logs([str(fleet)])]
    assert names == ["broken.csv", "drive1.h5", "drive2.h5", "drive3.h5"]
    assert [p.name for p in expand_logs([str(fleet / "drive[12].h5"), str(fleet / "drive1.h5")])] == ["drive1.h5",
                                                                                                      "drive2.h5"]
    with pytest.raises(LogError, match="no such log file, folder or matching file"):
        expand_logs([str(fleet / "*.ulg")])


def test_per_log_argv() -> None:
    argv = ["estimate", "a.h5", "b.h5", "--workers", "0", "--cache=/c", "--no-cache", "-o", "out", "--estimator", "mpo"]
    assert per_log_argv(argv, ["a.h5", "b.h5"], "estimate") == ["estimate", "{log}", "-o", "{output}", "--estimator",
                                                                 "mpo", "-q"]


def test_estimate_over_a_folder_resumes_and_matches_single_runs(fleet, tmp_path, capsys) -> None:
    out, cache, summary = tmp_path / "out", tmp_path / "cache", tmp_path / "summary.md"
    argv = ["estimate", str(fleet), "-o", str(out), "--workers", "0", "--cache", str(cache), "--summary", str(summary)]
    assert main(argv) == 2  # the broken log fails, the others are done
    table = capsys.readouterr().out
    assert "| broken.csv | failed |" in table and "3 of 4 logs done, 1 failed" in table
    assert summary.read_text().startswith("| log | status |")
    results = json.loads((tmp_path / "summary.md.json").read_text())
    assert [r["status"] for r in results] == [2, 0, 0, 0] and "broken.csv" in results[0]["error"]
    # Each log's output is what the single-log command writes.
    assert main(["estimate", str(fleet / "drive2.h5"), "-o", str(tmp_path / "single.h5"), "-q"]) == 0
    capsys.readouterr()
    batch, single = read_log(out / "drive2.h5", required=()), read_log(tmp_path / "single.h5", required=())
    for kind in ("est", "att", "ref"):
        np.testing.assert_array_equal(batch[kind].data, single[kind].data)
    # Resumed: nothing recomputed (the outputs untouched), except a log whose output is gone.
    stamps = {p.name: p.stat().st_mtime_ns for p in out.iterdir()}
    (out / "drive3.h5").unlink()
    assert main(argv) == 2
    assert {p.name: p.stat().st_mtime_ns for p in out.iterdir() if p.name != "drive3.h5"} == \
        {k: v for k, v in stamps.items() if k != "drive3.h5"}
    assert (out / "drive3.h5").is_file()


def test_compare_and_calibrate_over_a_glob(fleet, tmp_path, capsys) -> None:
    pattern = str(fleet / "drive*.h5")
    assert main(["compare", pattern, "--estimator", "ekf", "--workers", "0", "--no-cache",
                 "--results", str(tmp_path / "cmp")]) == 0
    table = capsys.readouterr().out
    assert table.count("| ok |") == 3 and "EKF roll" in table
    doc = json.loads((tmp_path / "cmp" / "drive1.json").read_text())
    assert doc["estimators"]["ekf"]["rms_deg"]["yaw"] < 5.0
    assert main(["calibrate", "harmonic", pattern, "-o", str(tmp_path / "cal"), "--workers", "0", "--no-cache"]) in (0, 2)
    table = capsys.readouterr().out
    assert table.count("| drive") == 3
    for line in table.splitlines()[2:5]:
        name = line.split("|")[1].strip().removesuffix(".h5")
        assert ("| ok |" in line) == (tmp_path / "cal" / f"{name}.json").is_file()


def test_on_a_local_dask_cluster(fleet, tmp_path, capsys) -> None:
    out = tmp_path / "out"
    assert main(["estimate", str(fleet / "drive1.h5"), str(fleet / "drive2.h5"), "-o", str(out), "--workers", "1",
                 "--no-cache"]) == 0
    assert "2 of 2 logs done" in capsys.readouterr().out
    assert sorted(p.name for p in out.iterdir()) == ["drive1.h5", "drive2.h5"]
