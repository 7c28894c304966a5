"""The ESKF's offline smoother through the Python API, the command line and the benchmark: the
filter's last row, a sigma never above the filter's, the same result for every segment length, and
a smaller error than the filter on a BROAD trial (scored with scipy, independently of the core)."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from mpo_ahrs import Eskf
from mpo_ahrs.cli import main
from mpo_ahrs.estimate import estimate
from mpo_ahrs.io import read_log, write_log
from mpo_ahrs.sim import simulate

SHARED = Path(os.environ.get("MPO_AHRS_SHARED", Path(__file__).resolve().parents[2] / "shared"))
BROAD = SHARED / "data" / "broad"


def _angle_deg(q_est: np.ndarray, q_ref: np.ndarray) -> np.ndarray:
    r = Rotation.from_quat(q_est[:, [1, 2, 3, 0]]) * Rotation.from_quat(q_ref[:, [1, 2, 3, 0]]).inv()
    return np.degrees(r.magnitude())


@pytest.fixture(scope="module")
def trial():
    from mpo_ahrs.readers.broad import read_broad_trial

    return read_broad_trial(BROAD / "07_undisturbed_fast_rotation_B.hdf5")


def test_smoother_against_the_filter_on_a_broad_trial(trial) -> None:
    imu, mag = trial.log["imu"], trial.log["mag"]
    filtered = Eskf().process(imu.t, imu.data, mag.t, mag.data)
    smoothed = Eskf().smooth(imu.t, imu.data, mag.t, mag.data)
    assert set(smoothed) == set(filtered)
    for k in ("quat", "gyro_bias", "sigma"):
        np.testing.assert_allclose(smoothed[k][-1], filtered[k][-1], atol=1e-12)
    np.testing.assert_array_equal(smoothed["flags"], filtered["flags"])
    assert np.all(smoothed["sigma"] <= filtered["sigma"] * (1 + 1e-9))
    assert np.all(np.isfinite(smoothed["quat"])) and np.all(np.isfinite(smoothed["sigma"]))
    scored = trial.movement[trial.ref_valid]
    ref = trial.log["ref"].data[scored]

    def rmse(out):
        return float(np.sqrt(np.mean(_angle_deg(out["quat"][trial.ref_valid][scored], ref) ** 2)))

    assert rmse(smoothed) < 0.9 * rmse(filtered), (rmse(smoothed), rmse(filtered))


def test_segment_length_changes_nothing_and_settings_apply(trial) -> None:
    imu = trial.log["imu"]
    n = len(imu.t)
    full = Eskf(tilt_noise=0.05).smooth(imu.t, imu.data, segment=n)
    for segment in (0, 97):
        part = Eskf(tilt_noise=0.05).smooth(imu.t, imu.data, segment=segment)
        for k in full:
            np.testing.assert_array_equal(part[k], full[k])
    other = Eskf().smooth(imu.t, imu.data)
    assert not np.array_equal(other["quat"], full["quat"])
    with pytest.raises(ValueError, match="segment"):
        Eskf().smooth(imu.t, imu.data, segment=-1)
    with pytest.raises(ValueError, match="does not increase"):
        Eskf(check_units=False).smooth(imu.t[::-1].copy(), imu.data)


def test_cli_smooth_matches_the_api(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    log = simulate("car", 1000, duration_s=120.0, distortion=False)
    src = tmp_path / "run.h5"
    write_log(log, src)
    assert main(["estimate", str(src), "--smooth", "-q", "-o", str(tmp_path / "s.h5")]) == 0
    assert "smoothed" in capsys.readouterr().out
    got = read_log(tmp_path / "s.h5", required=())
    _, res = estimate(read_log(src), "eskf", smooth=True)
    np.testing.assert_allclose(got["est"].data[:, :4], res.quat, atol=1e-12)
    assert got.meta.get("smoothed") is True
    _, filt = estimate(read_log(src), "eskf")
    assert not np.allclose(res.quat, filt.quat)
    assert main(["estimate", str(src), "--smooth", "--estimator", "ekf", "-q", "-o", str(tmp_path / "x.h5")]) == 2
    assert "cannot be smoothed" in capsys.readouterr().err


def test_benchmark_lists_the_smoother_as_non_causal(trial) -> None:
    from mpo_ahrs.bench import algorithms

    alg = algorithms.ALGORITHMS["eskf-smooth"]
    assert not alg.causal and alg.ours and "eskf-smooth" not in algorithms.PEERS
    from mpo_ahrs.bench.trials import load_trial

    tr = load_trial(str(BROAD / "07_undisturbed_fast_rotation_B.hdf5"))
    q, _ = algorithms.run("eskf-smooth", tr, True)
    imu, mag = trial.log["imu"], trial.log["mag"]
    direct = Eskf(**algorithms.defaults("eskf-smooth", True)).smooth(imu.t, imu.data, mag.t, mag.data)
    np.testing.assert_allclose(q, alg.to_ned(direct["quat"]), atol=1e-12)
