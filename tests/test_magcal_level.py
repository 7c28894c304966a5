"""Level ellipsoid calibration (``magcal.fit_ellipsoid_level``, ``calibrate ellipsoid --model
level``): attitude independent, for a vehicle that hardly tilts, against the Earth field's
horizontal and vertical strengths. Closed-form recovery of a known symmetric distortion, the
Gauss-Newton refinement against scipy, the refusals, the artefact, a short simulated car drive
judged on another drive of the same vehicle, and the CLI."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from scipy.optimize import least_squares
from scipy.spatial.transform import Rotation

from mpo_ahrs import magcal
from mpo_ahrs.calibrate import calibrate_ellipsoid
from mpo_ahrs.cli import main
from mpo_ahrs.estimate import FIELD_GATE, apply_calibration, calibration_settings
from mpo_ahrs.io import write_log
from mpo_ahrs.log import LogError, SensorLog
from mpo_ahrs.magcal import LevelCalibration, fit_ellipsoid_level, load_calibration
from mpo_ahrs.sim import simulate
from test_calibrate import clean_rms_deg  # heading RMS without the simulated disturbances

EARTH_NED = np.array([26.4, 2.7, 39.9])  # uT
H, D = math.hypot(26.4, 2.7), 39.9
S_SYM = np.array([[1.05, 0.04, -0.06], [0.04, 0.93, 0.05], [-0.06, 0.05, 1.07]])
B = np.array([12.0, -8.5, 17.0])
# What a level vehicle determines: S with S_zz = 1 and the effective vertical offset.
S_LEVEL = S_SYM - np.diag([0.0, 0.0, S_SYM[2, 2] - 1.0])
B_LEVEL = B + np.array([0.0, 0.0, (S_SYM[2, 2] - 1.0) * D])


def drive(rng: np.random.Generator, yaw: np.ndarray, tilt_deg: float, noise: float) -> tuple[np.ndarray, Rotation]:
    """Raw field ``S C_n^b m_n + b + noise`` along headings ``yaw`` (rad) with roll and pitch
    varying slowly (not with the heading) within ``tilt_deg``, and the attitudes (scipy)."""
    k = np.arange(len(yaw))
    tilt = np.radians(tilt_deg) * np.column_stack([np.sin(k * 0.0031 + 1.0), np.sin(k * 0.0047)])
    att = Rotation.from_euler("ZYX", np.column_stack([yaw, tilt]))
    return att.inv().apply(EARTH_NED) @ S_SYM.T + B + noise * rng.standard_normal((len(yaw), 3)), att


def wrap(a: np.ndarray) -> np.ndarray:
    return np.angle(np.exp(1j * a))


def test_closed_form_recovers_a_level_distortion():
    rng = np.random.default_rng(1)
    yaw = np.linspace(0, 6 * np.pi, 6000) + 0.3 * np.sin(np.linspace(0, 40, 6000))
    exact, _ = drive(rng, yaw, 0.0, 0.0)
    cal = fit_ellipsoid_level(exact, EARTH_NED, refine=False)
    # Noise free and level: the closed form is exact, b_z the effective vertical offset.
    np.testing.assert_allclose(cal.soft_iron, S_LEVEL, atol=1e-9)
    np.testing.assert_allclose(cal.offset, B_LEVEL, atol=1e-8)
    assert abs(cal.offset[2] - B[2]) > 2.0 and cal.model == "level" and cal.refinement == "closed form"
    assert (cal.horizontal_uT, cal.down_uT) == (pytest.approx(H), D)
    # (H, D) instead of the NED field: the same fit.
    np.testing.assert_allclose(fit_ellipsoid_level(exact, (H, D), refine=False).offset, cal.offset, atol=1e-12)

    m, att = drive(rng, yaw, 0.0, 0.125)
    for refine in (False, True):
        cal = fit_ellipsoid_level(m, EARTH_NED, refine=refine, source="synthetic")
        np.testing.assert_allclose(cal.soft_iron, S_LEVEL, atol=0.002)
        np.testing.assert_allclose(cal.offset, B_LEVEL, atol=0.05)
        np.testing.assert_allclose(cal.correction @ cal.soft_iron, np.eye(3), atol=1e-12)
        # The calibrated level field points at the magnetic heading.
        h = cal.apply(exact)
        psi_mag = yaw - math.atan2(EARTH_NED[1], EARTH_NED[0])
        np.testing.assert_allclose(wrap(np.arctan2(-h[:, 1], h[:, 0]) - psi_mag), 0.0, atol=0.003)
    # Fitness, recomputed: the field norm against sqrt(H^2 + D^2) before and after.
    f = math.hypot(H, D)
    rel = np.linalg.norm(cal.apply(m), axis=1) / f - 1.0
    assert cal.n_inliers > 0.99 * len(m)
    assert cal.after["rms_pct"] == pytest.approx(100 * math.sqrt(np.mean(rel**2)), rel=0.02)
    assert cal.after["rms_pct"] < 0.5 < 10 < cal.before["rms_pct"]
    assert cal.span.coverage["sectors"] == 12 and cal.span.coverage["max_gap_deg"] == 0


def test_gauss_newton_minimises_the_stacked_residual_and_uses_tilted_samples():
    """The refinement is the least-squares solution of the norm residual |W (m - b)| - F plus the
    weighted vertical one (independent: scipy on the same cost, written from scratch here)."""
    rng = np.random.default_rng(2)
    yaw = np.linspace(0, 8 * np.pi, 4000)
    m, _ = drive(rng, yaw, 4.0, 0.125)
    w_v = 0.7
    f = math.hypot(H, D)

    def cost(x: np.ndarray) -> np.ndarray:
        s = np.array([[x[0], x[1], x[2]], [x[1], x[3], x[4]], [x[2], x[4], 1.0]])
        c = np.linalg.solve(s, (m - x[5:]).T).T
        return np.concatenate([np.linalg.norm(c, axis=1) - f, w_v * (c[:, 2] - D)])

    def params(cal: LevelCalibration) -> np.ndarray:
        return np.r_[cal.soft_iron[0], cal.soft_iron[1, 1:], cal.offset]

    # No rejection (k_mad infinite): the closed form and its refinement on every sample.
    closed = fit_ellipsoid_level(m, EARTH_NED, refine=False, k_mad=math.inf)
    refined = fit_ellipsoid_level(m, EARTH_NED, vertical_weight=w_v, k_mad=math.inf)
    assert closed.n_inliers == refined.n_inliers == len(m)
    x0 = params(closed)
    ref = least_squares(cost, x0, xtol=1e-14, ftol=1e-14, gtol=1e-14).x
    gn = params(refined)
    np.testing.assert_allclose(gn, ref, atol=1e-7)
    assert np.sum(cost(gn) ** 2) <= np.sum(cost(x0) ** 2)
    # On tilted samples (here up to 4 deg) the refinement comes closer to the true distortion
    # (the closed form takes the tilt as noise on the ellipse; the norm residual does not see it).
    closed = fit_ellipsoid_level(m, EARTH_NED, refine=False)
    cal = fit_ellipsoid_level(m, EARTH_NED)
    assert cal.refinement == "gauss-newton" and cal.n_inliers > 0.99 * len(m)
    for err in (lambda c: np.linalg.norm(c.soft_iron - S_LEVEL), lambda c: np.linalg.norm(c.offset - B_LEVEL)):
        assert err(cal) < 0.8 * err(closed)


def test_refusals_name_the_reason():
    rng = np.random.default_rng(3)
    n = 3000
    # Straight drive: one heading.
    straight, _ = drive(rng, np.full(n, 0.4), 2.0, 0.125)
    with pytest.raises(ValueError, match=r"insufficient heading coverage: the horizontal field spreads 0\.\d\d uT"):
        fit_ellipsoid_level(straight, EARTH_NED)
    # Fewer than five distinct headings.
    four = np.repeat(np.radians([10.0, 100.0, 190.0, 280.0]), n // 4) + 0.02 * rng.standard_normal(n)
    with pytest.raises(ValueError, match="insufficient heading coverage: ([1-4] of 12 sectors|.*does not trace an ellipse)"):
        fit_ellipsoid_level(drive(rng, four, 0.5, 0.125)[0], EARTH_NED)
    # Half a turn: the ellipse is undetermined beyond the arc.
    half = np.linspace(0.0, 0.9 * np.pi, n)
    with pytest.raises(ValueError, match="insufficient heading coverage: [5-7] of 12 sectors, largest empty arc"):
        fit_ellipsoid_level(drive(rng, half, 0.5, 0.125)[0], EARTH_NED)
    # A constant (stuck) field.
    with pytest.raises(ValueError, match="insufficient heading coverage"):
        fit_ellipsoid_level(np.tile(B + EARTH_NED, (n, 1)), EARTH_NED)
    good, _ = drive(rng, np.linspace(0, 4 * np.pi, n), 1.0, 0.125)
    bad = good.copy()
    bad[1234, 2] = np.nan
    with pytest.raises(ValueError, match="non-finite value at sample 1234"):
        fit_ellipsoid_level(bad, EARTH_NED)
    with pytest.raises(ValueError, match="too few samples: 11 given, at least 12"):
        fit_ellipsoid_level(good[:11], EARTH_NED)
    with pytest.raises(ValueError, match="horizontal strength must be positive"):
        fit_ellipsoid_level(good, (0.0, 40.0))
    with pytest.raises(ValueError, match="shape"):
        fit_ellipsoid_level(good[:, :2], EARTH_NED)
    # Half the samples scattered far off the field: no ellipse is found.
    off = good.copy()
    off[::2] += rng.uniform(10, 30, (n // 2, 3))
    with pytest.raises(ValueError, match="do not lie on an ellipsoid: calibrated norm scatters by 1\\d\\.\\d %"):
        fit_ellipsoid_level(off, EARTH_NED)
    # Spikes of 40 uT in random directions: 30 % are rejected, 45 % are too many.
    for frac, ok in ((0.3, True), (0.45, False)):
        off = good.copy()
        idx = rng.choice(n, int(frac * n), replace=False)
        spike = rng.standard_normal((len(idx), 3))
        off[idx] += 40.0 * spike / np.linalg.norm(spike, axis=1, keepdims=True)
        if ok:
            cal = fit_ellipsoid_level(off, EARTH_NED)
            # (a spike tangent to the ellipsoid hardly changes the norm: kept, harmless)
            assert np.linalg.norm(cal.offset - B_LEVEL) < 0.5 and abs(cal.n_inliers - (n - len(idx))) < 0.02 * n
        else:
            with pytest.raises(ValueError, match=r"1[0-9]{3} of 3000 samples are outliers \(more than 40 %\)"):
                fit_ellipsoid_level(off, EARTH_NED)
    # A vehicle banking 15 deg is no level vehicle.
    with pytest.raises(ValueError, match=r"tilts too much for the level model: .* about 1\d\.\d deg of tilt"):
        fit_ellipsoid_level(drive(rng, np.linspace(0, 4 * np.pi, n), 15.0, 0.125)[0], EARTH_NED)
    # A field 3.5 times stronger in x than in y is no plausible distortion.
    squashed = good * [3.5, 1.0, 1.0]
    with pytest.raises(ValueError, match="implausible soft-iron matrix"):
        fit_ellipsoid_level(squashed, EARTH_NED)


def test_artefact_round_trip_and_estimate_applies_it(tmp_path):
    rng = np.random.default_rng(4)
    m, _ = drive(rng, np.linspace(0, 4 * np.pi, 2000), 1.0, 0.125)
    cal = fit_ellipsoid_level(m, EARTH_NED, t=np.arange(2000) * 0.01, source="drive")
    path = tmp_path / "level.json"
    cal.to_json(path)
    back = load_calibration(path)
    assert isinstance(back, LevelCalibration)
    np.testing.assert_array_equal(back.correction, cal.correction)
    np.testing.assert_array_equal(back.offset, cal.offset)
    assert (back.horizontal_uT, back.down_uT, back.refinement) == (cal.horizontal_uT, cal.down_uT, cal.refinement)
    assert back.span == cal.span and back.after == cal.after and back.residual_rms_uT == cal.residual_rms_uT
    doc = json.loads(path.read_text())
    assert doc["kind"] == "ellipsoid-level" and doc["model"]["model"] == "level"
    # estimate applies it as any field calibration, with the field gate.
    log = SensorLog()
    log.add("mag", np.arange(10.0), m[:10])
    np.testing.assert_allclose(apply_calibration(log, back)["mag"].data, (m[:10] - back.offset) @ back.correction.T)
    assert all(calibration_settings(back, "ekf", gps=True)[k] == v for k, v in FIELD_GATE.items())
    del doc["model"]["down_uT"]
    path.write_text(json.dumps(doc))
    with pytest.raises(magcal.CalibrationError, match="missing field 'down_uT'"):
        load_calibration(path)


# Tuning vehicles (seeds below 100); short drives keep the test fast.
VEHICLE = 7
DURATION_S = 400.0


@pytest.fixture(scope="module")
def car() -> tuple[SensorLog, SensorLog]:
    return (simulate("car", 2 * VEHICLE, vehicle_seed=VEHICLE, duration_s=DURATION_S),
            simulate("car", 2 * VEHICLE + 1, vehicle_seed=VEHICLE, duration_s=DURATION_S))


def test_car_drive_calibrated_without_attitude(car):
    cal_log, ev_log = car
    with pytest.raises(LogError, match="cover too little of the sphere|implausible soft-iron|not an ellipsoid"):
        calibrate_ellipsoid(cal_log, "sym")
    cal = calibrate_ellipsoid(cal_log, "auto")
    assert isinstance(cal, LevelCalibration) and "auto: the 3-D fit was refused" in cal.span.source
    np.testing.assert_array_equal(cal.offset, calibrate_ellipsoid(cal_log, "level").offset)
    assert clean_rms_deg(ev_log, None) > 10.0  # the distortion is real
    assert clean_rms_deg(ev_log, cal) < 1.0
    s, b = np.array(cal_log.meta["soft_iron"]), np.array(cal_log.meta["hard_iron_uT"])
    b_eff = b + np.array([0.0, 0.0, (s[2, 2] - 1.0) * cal_log.meta["earth_field_ned_uT"][2]])
    assert np.linalg.norm(cal.offset - b_eff) < 0.05 * np.linalg.norm(b)
    assert np.linalg.norm(cal.soft_iron - (s - np.diag([0, 0, s[2, 2] - 1]))) < 0.05 * np.linalg.norm(s)
    # The road anomalies are rejected, the field norm is flat after calibration.
    assert cal.n_inliers < len(cal_log["mag"]) and cal.after["std_pct"] < 0.5 < 5 < cal.before["std_pct"]
    # Without any field reference auto keeps the 3-D refusal and says what the level model needs.
    bare = SensorLog(dict(cal_log.streams), {k: v for k, v in cal_log.meta.items() if k != "earth_field_ned_uT"})
    with pytest.raises(LogError, match="cover too little of the sphere.*--field-ned"):
        calibrate_ellipsoid(bare, "auto")
    given = calibrate_ellipsoid(bare, "auto", field_ned=cal_log.meta["earth_field_ned_uT"])
    np.testing.assert_array_equal(given.offset, cal.offset)
    # The world model at the drive's GPS position (the simulator's field is not exactly the WMM).
    wmm = calibrate_ellipsoid(bare, "level", date=2025.5)
    assert abs(wmm.field_strength - cal.field_strength) < 2.0 and clean_rms_deg(ev_log, wmm) < 1.0


def test_cli_ellipsoid_level(car, tmp_path, capsys):
    cal_log, _ = car
    path = tmp_path / "drive.h5"
    write_log(cal_log, path)
    out, plots = tmp_path / "e.json", tmp_path / "plots"
    assert main(["calibrate", "ellipsoid", str(path), "-o", str(out), "--plots", str(plots)]) == 0
    text = capsys.readouterr().out
    assert "model auto: the 3-D fit was refused" in text and "effective vertical offset" in text
    cal = load_calibration(out)
    assert isinstance(cal, LevelCalibration)
    assert (plots / "ellipsoid-level_field_clouds.png").exists()
    field = ",".join(str(x) for x in cal_log.meta["earth_field_ned_uT"])
    assert main(["calibrate", "ellipsoid", str(path), "-o", str(tmp_path / "l.json"), "--model", "level",
                 "--field-ned", field]) == 0
    assert "model auto" not in capsys.readouterr().out
    np.testing.assert_allclose(load_calibration(tmp_path / "l.json").offset, cal.offset, atol=1e-9)


def test_auto_does_not_take_the_level_model_for_a_banking_aircraft():
    """Flight 1 (a tuning seed) banks 15-40 deg in its turns: the level model refuses it, and auto
    fits the full 3-D model, whose distance refinement determines it from that band of attitudes."""
    log = simulate("flight", 1, vehicle_seed=1)
    with pytest.raises(LogError, match="tilts too much"):
        calibrate_ellipsoid(log, "level")
    cal = calibrate_ellipsoid(log, "auto")
    assert not isinstance(cal, LevelCalibration) and cal.model == "sym"
    s = np.array(log.meta["soft_iron"])
    assert np.linalg.norm(cal.soft_iron - s) < 0.05 * np.linalg.norm(s)
