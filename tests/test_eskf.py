"""The error-state estimators (ESKF, ESMPO) through the Python API: settings, batch = streaming,
the simulated car, and a BROAD trial scored with an independent (scipy) error computation."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from mpo_ahrs import _core
from mpo_ahrs.estimate import ESTIMATORS, estimate
from mpo_ahrs.sim import simulate

SHARED = Path(os.environ.get("MPO_AHRS_SHARED", Path(__file__).resolve().parents[2] / "shared"))
BROAD = SHARED / "data" / "broad"
CLASSES = [_core.PyEskf, _core.PyEsmpo]


def _angle_deg(q_est: np.ndarray, q_ref: np.ndarray) -> np.ndarray:
    """Rotation angle of q_est q_ref^-1 (deg), by scipy (scalar-last)."""
    r = Rotation.from_quat(q_est[:, [1, 2, 3, 0]]) * Rotation.from_quat(q_ref[:, [1, 2, 3, 0]]).inv()
    return np.degrees(r.magnitude())


@pytest.mark.parametrize("cls", CLASSES)
def test_settings_are_named_and_checked(cls) -> None:
    names = cls.setting_names()
    for key in ("tilt_noise", "accel_lp_tau", "rest_gyro", "mag_norm_tol", "mag_dip_tol", "mag_accept_time",
                "accel_recover_time", "accel_reject", "declination", "output_lead"):
        assert key in names
    est = cls(mag_norm_tol=0.2, rest_time=2.0)
    assert est.settings()["mag_norm_tol"] == 0.2 and est.settings()["rest_time"] == 2.0
    with pytest.raises(ValueError, match="unknown"):
        cls(no_such_setting=1.0)
    with pytest.raises(ValueError, match="mag_dip_tol"):
        cls(mag_dip_tol=-1.0)


def test_registered_for_estimate() -> None:
    assert ESTIMATORS["eskf"]._CORE is _core.PyEskf and ESTIMATORS["esmpo"]._CORE is _core.PyEsmpo
    for flag in ("REST", "MAG_DISTURBED", "MAG_NEW_FIELD"):
        assert flag in _core.FLAGS


@pytest.mark.parametrize("cls", CLASSES)
def test_streaming_equals_batch(cls) -> None:
    rng = np.random.default_rng(1)
    n = 600
    t = np.arange(n) * 0.01
    w = 0.5 * np.sin(np.outer(t, [1.0, 0.7, 0.3])) + rng.normal(0, 0.01, (n, 3))
    f = np.tile([0.1, -0.2, -9.8], (n, 1)) + rng.normal(0, 0.05, (n, 3))
    imu = np.ascontiguousarray(np.hstack([w, f]))
    mag = np.ascontiguousarray(np.tile([20.0, 1.0, 40.0], (n, 1)) + rng.normal(0, 0.3, (n, 3)))
    batch = cls().process(t, imu, t, mag)
    s = cls()
    rows = []
    for k in range(n):
        s.update_mag(t[k] - 1e-4, list(mag[k]))
        s.update_imu(t[k], list(imu[k, :3]), list(imu[k, 3:]))
        rows.append(s.output()["quat"])
    # The streamed magnetometer comes just before each IMU sample, the batch one at the same
    # time (after it): the same information one sample apart, hence a small difference.
    assert np.all(np.isfinite(rows)) and np.all(np.isfinite(batch["quat"]))
    assert np.max(_angle_deg(np.array(rows), batch["quat"])[100:]) < 0.5
    assert np.all(np.isfinite(batch["sigma"])) and np.all(batch["sigma"] > 0)


@pytest.mark.parametrize("name", ["eskf", "esmpo"])
def test_simulated_car(name: str) -> None:
    log = simulate("car", 1000, distortion=False)
    _, res = estimate(log, name)
    ref = log["ref"]
    q_ref = np.array([np.interp(res.t, ref.t, ref.data[:, k]) for k in range(4)]).T
    q_ref /= np.linalg.norm(q_ref, axis=1, keepdims=True)
    err = _angle_deg(res.quat, q_ref)[res.t > 60.0]
    assert np.sqrt(np.mean(err**2)) < 1.0, f"{name}: {np.sqrt(np.mean(err ** 2)):.2f} deg"


@pytest.mark.parametrize("cls", CLASSES)
def test_broad_trial_accuracy_and_gains(cls) -> None:
    from mpo_ahrs.readers.broad import read_broad_trial

    tr = read_broad_trial(BROAD / "07_undisturbed_fast_rotation_B.hdf5")
    imu, mag = tr.log["imu"], tr.log["mag"]
    est = cls()
    out = est.process(imu.t, imu.data, mag.t, mag.data)
    scored = tr.movement[tr.ref_valid]
    err = _angle_deg(out["quat"][tr.ref_valid][scored], tr.log["ref"].data[scored])
    rmse = float(np.sqrt(np.mean(err**2)))
    # VQF (online, defaults) scores 1.75 deg on this trial with the benchmark's metric.
    assert rmse < 3.0, f"{cls.__name__}: {rmse:.2f} deg"
    if cls is _core.PyEsmpo:
        st = est.stats()
        assert st["gains_computed"] >= 1 and st["gains_failed"] == 0
        assert not np.any(out["flags"] & _core.FLAGS["GAIN_FAILED"])
