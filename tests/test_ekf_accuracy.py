"""Issue 2 acceptance: the EKF on undistorted car and flight runs, reporting seeds 1000-1019.

Settings are the defaults chosen on tuning seeds 0-99 (bench/tuning/tune.py); these seeds were not
used for tuning.
"""

from __future__ import annotations

import numpy as np
import pytest

from mpo_ahrs.estimate import estimate
from mpo_ahrs.evaluate import evaluate_log
from mpo_ahrs.sim import simulate

SEEDS = range(1000, 1020)
BOUNDS = {"car": (0.3, 0.3, 0.5), "flight": (0.5, 0.5, 1.0)}


@pytest.mark.parametrize("scenario", ["car", "flight"])
def test_ekf_accuracy_without_distortion(scenario: str) -> None:
    means = []
    for seed in SEEDS:
        log = simulate(scenario, seed, distortion=False)
        out, res = estimate(log, "ekf")
        assert np.all(np.isfinite(res.quat))
        summary, _ = evaluate_log(out)
        means.append([summary["errors_deg"][a]["mean"] for a in ("roll", "pitch", "yaw")])
    avg = np.mean(means, axis=0)
    print(f"{scenario}: mean abs error over seeds (deg) {avg.round(3)}, per-seed max {np.max(means, axis=0).round(3)}")
    for value, bound, name in zip(avg, BOUNDS[scenario], ("roll", "pitch", "yaw")):
        assert value <= bound, f"{scenario} {name}: {value:.3f} deg > {bound} deg"


def test_circles_have_no_360_spikes() -> None:
    """Ten minutes of driving in circles: yaw crosses 0/360 about 60 times; the wrapped
    innovation must keep the error small at every sample (the paper's EKF fails here)."""
    from mpo_ahrs.log import SensorLog
    from mpo_ahrs.rotations import euler_to_quat

    rate, duration, speed, radius = 100.0, 600.0, 10.0, 20.0
    t = np.arange(1, int(duration * rate) + 1) / rate
    w = speed / radius  # rad/s yaw rate, one turn every 12.6 s
    yaw = np.mod(w * t, 2 * np.pi)
    rng = np.random.default_rng(7)
    g = 9.80665
    # Level car, centripetal acceleration v*w to the right (+y) in the body.
    accel = np.column_stack([np.zeros_like(t), np.full_like(t, speed * w), np.full_like(t, -g)])
    accel += rng.normal(0, 0.05, accel.shape)
    gyro = np.column_stack([np.zeros_like(t), np.zeros_like(t), np.full_like(t, w)]) + rng.normal(0, 0.002, (len(t), 3))
    m_n = np.array([26.4, 2.7, 39.9])
    c, s = np.cos(yaw), np.sin(yaw)
    mag = np.column_stack([c * m_n[0] + s * m_n[1], -s * m_n[0] + c * m_n[1], np.full_like(t, m_n[2])])
    mag += rng.normal(0, 0.2, mag.shape)
    tg = t[:: int(rate)]
    yg = np.mod(w * tg, 2 * np.pi)
    gps = np.column_stack([np.full_like(tg, 38.0), np.full_like(tg, 46.0), np.full_like(tg, 1350.0),
                           speed * np.cos(yg), speed * np.sin(yg), np.zeros_like(tg)])
    log = SensorLog(meta={"vehicle": "car", "declination_deg": float(np.degrees(np.arctan2(m_n[1], m_n[0])))})
    log.add("imu", t, np.hstack([gyro, accel])).add("mag", t, mag).add("gps", tg, gps)
    log.add("ref", t, euler_to_quat(np.zeros_like(t), np.zeros_like(t), yaw))
    out, _ = estimate(log, "ekf")
    # Starting in a 5 m/s^2 turn, levelling is off by 27° at first; judge after it converged.
    summary, err = evaluate_log(out, skip_s=20.0)
    assert summary["max_abs_yaw_error_deg"] < 2.0
    assert np.max(np.abs(err.roll)) < 2.0
    assert np.count_nonzero(np.abs(np.diff(yaw)) > np.pi) > 40
