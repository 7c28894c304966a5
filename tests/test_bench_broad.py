"""`mpo-ahrs bench broad` / `bench speed`: peer conventions, the official metric, a published figure,
the cache, the CLI and its errors."""

from __future__ import annotations

import json
import os
import shutil
from pathlib import Path

import numpy as np
import pytest
import scipy.io
from scipy.spatial.transform import Rotation

from mpo_ahrs.bench import algorithms, conventions
from mpo_ahrs.bench.metric import errors_deg, group_table, objective, trial_rmse
from mpo_ahrs.bench.runner import Executor, Job
from mpo_ahrs.bench.speed import STREAMING, measure, speed_table, synthetic_trial
from mpo_ahrs.bench.tagp import search, sweep_for
from mpo_ahrs.bench.trials import Trial, find_trials, load_trial, select_trials
from mpo_ahrs.cli import main
from mpo_ahrs.log import LogError
from mpo_ahrs.rotations import quat_to_dcm

SHARED = Path(os.environ.get("MPO_AHRS_SHARED", Path(__file__).resolve().parents[2] / "shared"))
BROAD = SHARED / "data" / "broad"

#: Earth-frame axes written out by hand: columns are the X frame's axes in NED coordinates.
M_NED_FROM = {
    "ENU": np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]]),  # x east, y north, z up
    "NWU": np.array([[1.0, 0.0, 0.0], [0.0, -1.0, 0.0], [0.0, 0.0, -1.0]]),  # x north, y west, z up
    "NED": np.eye(3),
}
CONVERT = {"ENU": conventions.from_enu, "NWU": conventions.from_nwu, "NED": conventions.from_ned}
NORTH_UP = {"ENU": ([0, 1, 0], [0, 0, 1]), "NWU": ([1, 0, 0], [0, 0, 1]), "NED": ([1, 0, 0], [0, 0, -1])}


def _scalar_first(r: Rotation) -> np.ndarray:
    return r.as_quat()[..., [3, 0, 1, 2]]


@pytest.mark.parametrize("frame", ["ENU", "NWU", "NED"])
def test_conversion_maps_frames(frame: str) -> None:
    """A sensor-to-X rotation converted to NED equals M_(NED<-X) C_X, and the sensor directions
    that point north and up in X point north and up in NED."""
    r = Rotation.random(50, random_state=3)
    q_ned = CONVERT[frame](_scalar_first(r))
    c_x = r.as_matrix()
    np.testing.assert_allclose(quat_to_dcm(q_ned), M_NED_FROM[frame] @ c_x, atol=1e-12)
    north_x, up_x = (np.array(v, float) for v in NORTH_UP[frame])
    b_north = np.einsum("kji,j->ki", c_x, north_x)  # C_X^T north_X: the sensor vector pointing north
    b_up = np.einsum("kji,j->ki", c_x, up_x)
    np.testing.assert_allclose(np.einsum("kij,kj->ki", quat_to_dcm(q_ned), b_north), np.tile([1, 0, 0], (50, 1)),
                               atol=1e-12)
    np.testing.assert_allclose(np.einsum("kij,kj->ki", quat_to_dcm(q_ned), b_up), np.tile([0, 0, -1], (50, 1)),
                               atol=1e-12)


def _static_trial(rot_ned: Rotation, n: int = 3000, rate: float = 100.0, field=(20.0, 0.0, 45.0)) -> Trial:
    """A motionless sensor at a known sensor-to-NED attitude: zero rates, specific force
    C_n^b (0, 0, −g), field C_n^b m_n."""
    c = rot_ned.as_matrix()
    f_b = c.T @ np.array([0.0, 0.0, -9.81])
    m_b = c.T @ np.asarray(field)
    imu = np.ascontiguousarray(np.hstack([np.zeros((n, 3)), np.tile(f_b, (n, 1))]))
    q = np.tile(_scalar_first(rot_ned), (n, 1))
    return Trial("static", "", (), rate, np.arange(n) / rate, imu, np.ascontiguousarray(np.tile(m_b, (n, 1))),
                 q, np.ones(n, bool))


@pytest.mark.parametrize("name", ["vqf", "vqf-offline", "fusion", "madgwick", "mahony", "ahrs-ekf", "eskf"])
def test_peer_output_is_sensor_to_ned(name: str) -> None:
    """Each library, with its conversion, recovers a known attitude (yaw 30°, pitch 10°, roll −20°)
    of a motionless sensor: this checks the library's convention, not only our formula."""
    truth = Rotation.from_euler("ZYX", [30.0, 10.0, -20.0], degrees=True)
    tr = _static_trial(truth)
    # The ahrs EKF compares the field with a reference (by default Munich's): give it this one's dip.
    params = {"magnetic_ref": float(np.degrees(np.arctan2(45.0, 20.0)))} if name == "ahrs-ekf" else {}
    q9, _ = algorithms.run(name, tr, True, params)
    q6, _ = algorithms.run(name, tr, False)
    e9 = errors_deg(q9[-100:], tr.ref[-100:])
    e6 = errors_deg(q6[-100:], tr.ref[-100:])
    assert np.max(e9["total"]) < 0.3, (name, e9["total"][-1])
    assert np.max(e6["inclination"]) < 0.3, (name, e6["inclination"][-1])


def test_metric_against_constructed_errors() -> None:
    """Errors built as a heading rotation h about the vertical times a tilt i about a horizontal axis:
    the metric returns |h| and |i|, the total equals scipy's rotation angle, RMSE and group means as numpy."""
    rng = np.random.default_rng(7)
    n = 400
    ref = Rotation.random(n, random_state=8)
    h = rng.uniform(-170, 170, n)
    i = rng.uniform(0, 60, n)
    axis_angle = rng.uniform(0, 2 * np.pi, n)
    horiz = np.column_stack([np.cos(axis_angle), np.sin(axis_angle), np.zeros(n)])
    err = Rotation.from_euler("z", h[:, None], degrees=True) * Rotation.from_rotvec(horiz * np.radians(i)[:, None])
    est = err * ref
    e = errors_deg(_scalar_first(est), _scalar_first(ref))
    np.testing.assert_allclose(e["heading"], np.abs(h), atol=1e-8)
    np.testing.assert_allclose(e["inclination"], i, atol=1e-6)
    np.testing.assert_allclose(e["total"], np.degrees(err.magnitude()), atol=1e-6)
    mask = rng.random(n) < 0.6
    r = trial_rmse(_scalar_first(est), _scalar_first(ref), mask)
    assert r["heading"] == pytest.approx(np.sqrt(np.mean(h[mask] ** 2)), abs=1e-8)
    assert r["inclination"] == pytest.approx(np.sqrt(np.mean(i[mask] ** 2)), abs=1e-6)
    per = {"a": {"total": 1.0, "heading": 0.5, "inclination": 0.2},
           "b": {"total": 3.0, "heading": 2.0, "inclination": 0.4},
           "c": {"total": 2.0, "heading": 1.0, "inclination": 0.9}}
    table = group_table(per, {"all_trials": ["a", "b", "c"], "g": ["a", "c"], "absent": ["z"]})
    assert table["all_trials"]["total"] == pytest.approx(2.0) and table["all_trials"]["worst_trial"] == "b"
    assert table["g"]["inclination"] == pytest.approx(0.55) and table["g"]["trials"] == 2
    assert "absent" not in table
    assert objective(per, True) == pytest.approx(2.0) and objective(per, False) == pytest.approx(0.5)
    assert objective({**per, "d": {"total": float("nan"), "inclination": 1.0}}, True) == float("inf")


@pytest.fixture(scope="module")
def broad_paths() -> list[Path]:
    return find_trials(BROAD)


def _mean_rmse(ex: Executor, name: str, nine_d: bool, paths: list[Path]) -> dict[str, float]:
    res = ex.run([Job.make(name, nine_d, {}, p) for p in paths])
    return {k: float(np.mean([r["rmse"][k] for r in res])) for k in ("total", "heading", "inclination")}


def test_published_figures_reproduced(broad_paths: list[Path]) -> None:
    """VQF online 9D 2.278 / 2.148 / 0.600 and 6D 0.600, offlineVQF 1.905 / 1.812 / 0.473, Fusion 9D
    12.443 / 9.607 / 5.857: figures of an independent script on the same 22 trials, within 0.05°."""
    assert len(broad_paths) == 22
    ex = Executor(cache_dir=None, workers=0, progress=False)
    published = {("vqf", True): (2.278, 2.148, 0.600), ("vqf-offline", True): (1.905, 1.812, 0.473),
                 ("fusion", True): (12.443, 9.607, 5.857)}
    for (name, nine_d), want in published.items():
        got = _mean_rmse(ex, name, nine_d, broad_paths)
        np.testing.assert_allclose([got["total"], got["heading"], got["inclination"]], want, atol=0.05,
                                   err_msg=name)
    assert _mean_rmse(ex, "vqf", False, broad_paths)["inclination"] == pytest.approx(0.600, abs=0.05)


def test_mat_trial_scores_like_hdf5(tmp_path: Path, broad_paths: list[Path]) -> None:
    """A trial re-published as a MATLAB v5 file gives the same RMSEs as its HDF5 original."""
    import h5py

    src = broad_paths[0]
    with h5py.File(src) as f:
        data = {k: np.asarray(f[k]) for k in ("imu_gyr", "imu_acc", "imu_mag", "opt_quat", "opt_pos", "movement")}
        data["sampling_rate"] = float(np.asarray(f.attrs["sampling_rate"]).reshape(-1)[0])
    scipy.io.savemat(tmp_path / f"{src.stem}.mat", data)
    shutil.copy(BROAD / "trials.json", tmp_path / "trials.json")
    (mat,) = find_trials(tmp_path)
    assert mat.suffix == ".mat"
    ex = Executor(cache_dir=None, workers=0, progress=False)
    a, b = (ex.run([Job.make("vqf", True, {}, p)])[0] for p in (src, mat))
    assert a["rmse"] == pytest.approx(b["rmse"], abs=1e-9)
    assert load_trial(str(mat)).groups == load_trial(str(src)).groups


def test_cache_resumes_and_survives_torn_files(tmp_path: Path, broad_paths: list[Path]) -> None:
    paths = select_trials(broad_paths, ["2", "27", "24"])
    jobs = [Job.make("vqf", True, {"tauAcc": 2.0}, p) for p in paths]
    first = Executor(cache_dir=tmp_path, workers=0, progress=False)
    part = first.run(jobs[:2])  # an "interrupted" sweep: two of three done
    assert (first.computed, first.cached) == (2, 0)
    second = Executor(cache_dir=tmp_path, workers=0, progress=False)
    full = second.run(jobs)
    assert (second.computed, second.cached) == (1, 2)
    assert [r["rmse"] for r in full[:2]] == [r["rmse"] for r in part]
    fresh = Executor(cache_dir=None, workers=0, progress=False).run(jobs)
    assert [r["rmse"] for r in full] == [r["rmse"] for r in fresh]
    # A torn write (interrupted mid-file) is recomputed; the defaults given explicitly are the default run.
    next((tmp_path / "vqf").glob("*.json")).write_text('{"rmse": ')
    third = Executor(cache_dir=tmp_path, workers=0, progress=False)
    third.run(jobs)
    assert (third.computed, third.cached) == (1, 2)
    assert Job.make("vqf", True, {"tauAcc": 3.0, "tauMag": 9.0}, paths[0]) == Job.make("vqf", True, {}, paths[0])
    assert Job.make("vqf", True, {"tauAcc": 3.0}, paths[0]).key() != Job.make("vqf", False, {}, paths[0]).key()


def test_cache_key_follows_the_core_and_the_python_sources(tmp_path: Path) -> None:
    """Our runs' version (part of every cache key) changes with the compiled core and with any
    Python source of the package (the settings it adds) but the benchmark's reporting, not with
    other files."""
    core, pkg = tmp_path / "core.so", tmp_path / "pkg"
    (pkg / "sub").mkdir(parents=True)
    core.write_bytes(b"core v1")
    (pkg / "estimate.py").write_text("X = 1\n")
    (pkg / "sub" / "a.py").write_text("Y = 2\n")
    base = algorithms.code_digest(core, pkg)
    (pkg / "notes.txt").write_text("not code")
    assert algorithms.code_digest(core, pkg) == base
    (pkg / "sub" / "a.py").write_text("Y = 3\n")
    edited = algorithms.code_digest(core, pkg)
    # The benchmark's scheduling and reporting modules are left out: editing them keeps the cache.
    (pkg / "sub" / "report.py").write_text("Z = 1\n")
    assert algorithms.code_digest(core, pkg, ("sub/report.py",)) == edited != algorithms.code_digest(core, pkg)
    assert "bench/report.py" in algorithms.NOT_IN_RESULTS and "bench/runner.py" not in algorithms.NOT_IN_RESULTS
    core.write_bytes(b"core v2")
    assert len({base, edited, algorithms.code_digest(core, pkg)}) == 3
    assert algorithms.version("ekf").startswith("core-") and algorithms.version("ekf") == algorithms.version("mpo")


def test_tagp_on_dask_matches_in_process(tmp_path: Path, broad_paths: list[Path]) -> None:
    """The quick VQF grid on a local Dask cluster of one worker, and on an existing cluster given by
    its scheduler address: the same optimum as in this process, no worse than the defaults (which are
    in the grid), and a rerun is served from the cache."""
    from dask.distributed import LocalCluster

    paths = select_trials(broad_paths, ["2", "27"])
    sweep = sweep_for("vqf", True, quick=True)
    quiet = {"log": lambda s: None}
    with Executor(cache_dir=tmp_path, workers=1, progress=False) as ex:
        on_dask = search(ex, "vqf", True, paths, sweep, **quiet)
        assert ex.computed == len(sweep.points()) * len(paths)
    with LocalCluster(n_workers=1, threads_per_worker=1, dashboard_address=":0") as cluster, \
            Executor(cache_dir=None, scheduler=cluster.scheduler_address, progress=False) as ex:
        remote = search(ex, "vqf", True, paths, sweep, **quiet)
        assert "scheduler" in ex.describe() and ex.computed == len(sweep.points()) * len(paths)
    local = search(Executor(cache_dir=None, workers=0, progress=False), "vqf", True, paths, sweep, **quiet)
    for r in (remote, local):
        assert on_dask.params == r.params and on_dask.value == pytest.approx(r.value, abs=1e-12)
    default = objective({p.stem: r["rmse"] for p, r in zip(paths, Executor(workers=0).run(
        [Job.make("vqf", True, {}, p) for p in paths]))}, True)
    assert on_dask.value <= default + 1e-12 and len(on_dask.history) == len(sweep.points())
    rerun = Executor(cache_dir=tmp_path, workers=0, progress=False)
    search(rerun, "vqf", True, paths, sweep, **quiet)
    assert rerun.computed == 0


def test_cli_json_on_two_trials(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "r.json"
    csv_path = tmp_path / "r.csv"
    rc = main(["bench", "broad", str(BROAD), "--trials", "2", "27", "--algorithms", "eskf", "vqf", "--tagp",
               "--quick", "--set", "vqf.tauAcc=2", "--workers", "0", "--cache", str(tmp_path / "c"),
               "--json", str(out), "--csv", str(csv_path), "--markdown", str(tmp_path / "r.md"),
               "--plots", str(tmp_path / "p"), "--trial", "27", "-q"])
    assert rc == 0
    text = capsys.readouterr().out
    assert "2 BROAD trials" in text and "02 27" in text and "vibration (1)" in text
    rep = json.loads(out.read_text())
    assert [t["name"][:2] for t in rep["trials"]] == ["02", "27"]
    runs = {(r["algorithm"], r["dim"], r["config"]): r for r in rep["runs"]}
    assert set(runs) == {(a, d, c) for a in ("eskf", "vqf") for d in ("9D", "6D") for c in ("default", "tagp")} | {
        ("vqf", "9D", "set"), ("vqf", "6D", "set")}
    assert runs[("vqf", "9D", "set")]["params"] == {"tauAcc": 2}
    # The report's VQF 9D figure is the metric applied to a direct call of the library.
    import vqf

    tr = load_trial(str(select_trials(find_trials(BROAD), ["27"])[0]))
    q = conventions.from_enu(vqf.VQF(1 / tr.rate).updateBatch(tr.imu[:, :3].copy(), tr.imu[:, 3:].copy(),
                                                                 tr.mag)["quat9D"])
    assert runs[("vqf", "9D", "default")]["per_trial"][tr.name]["total"] == pytest.approx(
        trial_rmse(q, tr.ref, tr.scored)["total"], abs=1e-9)
    assert runs[("vqf", "9D", "tagp")]["objective"] <= runs[("vqf", "9D", "default")]["groups"]["all_trials"]["total"]
    assert runs[("eskf", "9D", "default")]["groups"]["vibration"]["trials"] == 1
    assert (tmp_path / "p" / "broad_groups.png").stat().st_size > 10_000
    assert (tmp_path / "p" / "broad_trial_27.png").stat().st_size > 10_000
    md = (tmp_path / "r.md").read_text()
    assert "| ours ESKF TAGP in-sample |" in md and "| VQF default |" in md and "vibration (1)" in md
    rows = csv_path.read_text().splitlines()
    assert rows[0].startswith("algorithm,label,config,causal,dim,scope,name") and len(rows) > 20


def test_cli_errors(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["bench", "broad", str(tmp_path), "--workers", "0"]) == 2
    assert "no BROAD trial files" in capsys.readouterr().err
    (tmp_path / "x.hdf5").write_text("not a trial")
    assert main(["bench", "broad", str(tmp_path), "--workers", "0"]) == 2
    assert "neither HDF5 nor a MATLAB MAT file" in capsys.readouterr().err
    assert main(["bench", "broad", str(tmp_path / "missing"), "--workers", "0"]) == 2
    assert "not a folder" in capsys.readouterr().err
    assert main(["bench", "broad", str(BROAD), "--trials", "99", "--workers", "0"]) == 2
    assert "99 not found" in capsys.readouterr().err
    assert main(["bench", "broad", str(BROAD), "--algorithms", "vqf", "--set", "fusion.gain=1", "--workers", "0"]) == 2
    assert "fusion is not among the algorithms run" in capsys.readouterr().err
    assert main(["bench", "broad", str(BROAD), "--trial", "27", "--workers", "0"]) == 2
    assert "--plots" in capsys.readouterr().err
    with pytest.raises(LogError, match="not found"):
        select_trials(find_trials(BROAD), ["01"])


def test_missing_peer_is_skipped(monkeypatch: pytest.MonkeyPatch, tmp_path: Path,
                                 capsys: pytest.CaptureFixture[str]) -> None:
    real = algorithms.importlib.util.find_spec
    monkeypatch.setattr(algorithms.importlib.util, "find_spec", lambda n, *a: None if n == "imufusion" else real(n, *a))
    rc = main(["bench", "broad", str(BROAD), "--trials", "2", "--algorithms", "fusion", "vqf", "--dims", "6D",
               "--workers", "0", "--no-cache", "--json", str(tmp_path / "r.json"), "-q"])
    assert rc == 0
    assert "skipping fusion: the optional package 'imufusion' is not installed" in capsys.readouterr().out
    rep = json.loads((tmp_path / "r.json").read_text())
    assert {r["algorithm"] for r in rep["runs"]} == {"vqf"} and rep["skipped"]


def test_speed_ratios(tmp_path: Path) -> None:
    table = speed_table(measure(["eskf", "vqf", "madgwick"], [True], samples=3000, reps=1, stream_samples=0))
    assert set(table) == {"eskf 9D", "vqf 9D", "madgwick 9D"}
    fastest = table["eskf 9D"]["fastest_peer"]
    assert fastest in ("vqf 9D", "madgwick 9D") and table[fastest]["ratio_to_fastest_peer"] == 1.0
    for r in table.values():
        assert r["samples_per_s_cpu"] == pytest.approx(r["samples"] / r["cpu_s"])
        assert r["ratio_to_fastest_peer"] == pytest.approx(r["samples_per_s_cpu"] / table[fastest]["samples_per_s_cpu"])
    assert main(["bench", "speed", "--algorithms", "vqf", "eskf", "--dims", "6D", "--samples", "2000", "--reps", "1",
                 "--stream-samples", "100", "--json", str(tmp_path / "s.json"), "--csv", str(tmp_path / "s.csv"),
                 "-q"]) == 0
    results = json.loads((tmp_path / "s.json").read_text())["results"]
    assert set(results) == {"vqf 6D", "eskf 6D", "vqf-stream 6D", "eskf-stream 6D"}
    assert results["eskf-stream 6D"]["samples"] == 100 and results["eskf 6D"]["samples"] == 2000


def test_streaming_cases_feed_the_filters_sample_by_sample() -> None:
    """The streaming runners give what the batch calls give: ours bit for bit (batch equals
    streaming), VQF's per-sample update its updateBatch."""
    tr = synthetic_trial(500)
    for nine_d in (True, False):
        batch, _ = algorithms.ALGORITHMS["eskf"].runner(tr, nine_d, {})
        assert np.array_equal(STREAMING["eskf"](tr, nine_d)["quat"], batch[-1])
        if algorithms.available("vqf"):
            batch, _ = algorithms.ALGORITHMS["vqf"].runner(tr, nine_d, {})
            assert np.allclose(STREAMING["vqf"](tr, nine_d), batch[-1], atol=1e-12)


def test_euler_mpo_keeps_its_tilt_through_fast_translation(broad_paths: list[Path]) -> None:
    """Fast translation rejects the accelerometer for seconds at a time. The Euler-angle MPO must
    keep the tilt in its design meanwhile (a withheld measurement is not an absent one): when the
    tilt left the design, its heading channel corrected roll and pitch through the kinematics and
    the estimate diverged (trial 16: 144° total, 18: 108°), far from the Euler-angle EKF's 5.6° and
    1.0° (the EKF itself fails trial 15, 22°: both filters integrate the Euler-angle model)."""
    for p in select_trials(broad_paths, ["15", "16", "18"]):
        tr = load_trial(str(p))
        q, stats = algorithms.run("mpo", tr, True)
        ekf, _ = algorithms.run("ekf", tr, True)
        got, ref = trial_rmse(q, tr.ref, tr.scored), trial_rmse(ekf, tr.ref, tr.scored)
        assert got["inclination"] < 3.0 * ref["inclination"] + 1.0, (p.name, got, ref)
        assert got["total"] < 2.0 * ref["total"] + 10.0, (p.name, got, ref)
