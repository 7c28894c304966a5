"""Calibration workflow (``mpo_ahrs.calibrate``) and the attitude-aided vector fit
(``magcal.fit_vector``): geometry against scipy, recovery of known distortions, the reduced
acceptance study of issue 3 on simulated car drives, the online harmonic calibration fed with the
GPS course as the drive goes, refusals, the CLI and the application in ``estimate``."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from scipy.spatial.transform import Rotation, Slerp

from mpo_ahrs.calibrate import (
    calibrate_ellipsoid,
    calibrate_harmonic,
    calibrate_vector,
    harmonic_data,
    heading_errors,
    magnetic_heading,
    screen_field,
)
from mpo_ahrs.cli import main
from mpo_ahrs.estimate import apply_calibration
from mpo_ahrs.evaluate import interpolate_quat
from mpo_ahrs.io import write_log
from mpo_ahrs.log import LogError, SensorLog
from mpo_ahrs.magcal import HarmonicRls, VectorCalibration, fit_harmonic, fit_vector, load_calibration
from mpo_ahrs.sim import simulate

DEG = math.pi / 180.0
EARTH_NED = np.array([26.4, 2.7, 39.9])
# A general (non-symmetric: includes a mounting rotation) soft iron and a hard iron, uT.
S_GEN = np.array([[1.05, 0.04, -0.06], [-0.02, 0.93, 0.05], [0.07, -0.03, 1.08]])
B = np.array([11.0, -7.5, 15.0])


def scipy_quat(q_wxyz: np.ndarray) -> Rotation:
    return Rotation.from_quat(np.column_stack([q_wxyz[:, 1:], q_wxyz[:, :1]]))


# ------------------------------------------------------------------------------------ geometry


def test_magnetic_heading_of_a_rotated_field_is_the_yaw_minus_the_field_azimuth():
    rng = np.random.default_rng(1)
    n = 500
    yaw, pitch, roll = rng.uniform(-np.pi, np.pi, n), rng.uniform(-1.2, 1.2, n), rng.uniform(-1.4, 1.4, n)
    c_bn = Rotation.from_euler("ZYX", np.column_stack([yaw, pitch, roll]))  # body -> NED
    m_b = c_bn.inv().apply(EARTH_NED)
    expected = np.mod(yaw - math.atan2(EARTH_NED[1], EARTH_NED[0]), 2 * np.pi)
    got = magnetic_heading(m_b, roll, pitch)
    np.testing.assert_allclose(np.angle(np.exp(1j * (got - expected))), 0.0, atol=1e-12)
    assert np.all((got >= 0) & (got < 2 * np.pi))


def test_interpolate_quat_matches_slerp_and_survives_sign_flips():
    rng = np.random.default_rng(2)
    t_src = np.arange(200) * 0.01
    rot = Rotation.from_rotvec(np.cumsum(rng.normal(0, 0.01, (200, 3)), axis=0))
    xyzw = rot.as_quat()
    q = np.column_stack([xyzw[:, 3], xyzw[:, :3]])
    q[::3] *= -1.0  # the same rotations, scalar sign flipped
    t = np.sort(rng.uniform(0, t_src[-1], 300))
    got = interpolate_quat(t_src, q, t)
    ref = Slerp(t_src, rot)(t)
    angle = (scipy_quat(got).inv() * ref).magnitude()
    assert np.max(angle) < 1e-6


# --------------------------------------------------------------------------------- vector fit


def orientations(rng: np.random.Generator, n: int, tilt_deg: float) -> Rotation:
    """Headings all round, roll/pitch within +-tilt_deg (a car-like swing)."""
    e = np.column_stack([np.linspace(0, 6 * np.pi, n), rng.uniform(-1, 1, (n, 2)) * tilt_deg * DEG])
    return Rotation.from_euler("ZYX", e)


def test_fit_vector_recovers_a_general_distortion_robustly():
    rng = np.random.default_rng(3)
    n = 3000
    p = orientations(rng, n, 5.0).inv().apply(EARTH_NED)
    m = p @ S_GEN.T + B + 0.1 * rng.standard_normal((n, 3))
    # Passing disturbances: 5 % of the samples pushed by 5-15 uT.
    bad = rng.choice(n, 150, replace=False)
    m[bad] += rng.uniform(5, 15, (150, 1)) * rng.standard_normal((150, 3)) / math.sqrt(3)
    cal = fit_vector(m, p, t=np.arange(n) * 0.01, source="synthetic", reference="truth")
    assert isinstance(cal, VectorCalibration) and cal.model == "vector"
    assert np.linalg.norm(cal.offset - B) < 0.01 * np.linalg.norm(B)
    assert np.linalg.norm(cal.soft_iron - S_GEN) < 0.005 * np.linalg.norm(S_GEN)
    np.testing.assert_allclose(cal.correction @ cal.soft_iron, np.eye(3), atol=1e-12)
    assert n - 160 <= cal.n_inliers <= n - 130
    # The calibrated field is the expected one; its norm spread is recomputed here.
    good = np.setdiff1d(np.arange(n), bad)
    np.testing.assert_allclose(cal.apply(m[good]), p[good], atol=0.6)
    rel = np.linalg.norm(cal.apply(m[good]), axis=1) / np.linalg.norm(EARTH_NED) - 1
    assert cal.after["rms_pct"] == pytest.approx(100 * np.sqrt(np.mean(rel**2)), rel=0.05)
    assert cal.after["rms_pct"] < 0.5 < 10 < cal.before["rms_pct"]
    # Predicted 1-sigma of |b| against the scatter of repeated noise draws (white noise model).
    draws = [fit_vector(p @ S_GEN.T + B + 0.1 * np.random.default_rng(k).standard_normal((n, 3)), p).offset
             for k in range(20)]
    sd = np.sqrt(np.sum(np.var(draws, axis=0)))
    assert 0.5 * sd < cal.conditioning["sigma_offset_uT"] < 2.0 * sd
    # Noise free: exact.
    exact = fit_vector(p @ S_GEN.T + B, p)
    np.testing.assert_allclose(exact.soft_iron, S_GEN, atol=1e-9)
    np.testing.assert_allclose(exact.offset, B, atol=1e-8)


def test_fit_vector_rejects_a_load_held_in_a_steady_turn():
    """A switched load during a steady attitude is absorbed by S when the robust fit starts from
    all samples (its residuals then hide among the others); the trimmed start keeps it out."""
    rng = np.random.default_rng(7)
    n = 5000
    e = np.column_stack([np.linspace(0, 6 * np.pi, n), rng.uniform(-1, 1, (n, 2)) * 20 * DEG])
    turn = np.arange(n) >= 0.8 * n  # the last 20 %: a slow 30-degree banked turn with the load on
    e[turn] = np.column_stack([np.linspace(0, 0.5, turn.sum()), np.full(turn.sum(), 3 * DEG),
                               np.full(turn.sum(), 30 * DEG)])
    p = Rotation.from_euler("ZYX", e).inv().apply(EARTH_NED)
    m = p @ S_GEN.T + B + 0.1 * rng.standard_normal((n, 3))
    m[turn] += np.array([-0.2, 1.9, 5.8])
    # Independent: ordinary least squares over all samples is pulled by about 0.07 in S...
    design = np.column_stack([p, np.ones(n)])
    ols = np.linalg.lstsq(design, m, rcond=None)[0]
    assert np.linalg.norm(ols[:3].T - S_GEN) > 0.03
    # ...the robust fit is not, and rejects exactly the loaded samples.
    cal = fit_vector(m, p)
    assert np.linalg.norm(cal.soft_iron - S_GEN) < 0.002 and np.linalg.norm(cal.offset - B) < 0.05
    assert cal.n_inliers == n - turn.sum()


def test_fit_vector_refuses_poor_data():
    rng = np.random.default_rng(4)
    flat = orientations(rng, 2000, 0.0).inv().apply(EARTH_NED)
    with pytest.raises(ValueError, match="third direction"):
        fit_vector(flat @ S_GEN.T + B + 0.1 * rng.standard_normal((2000, 3)), flat)
    straight = Rotation.from_euler("ZYX", np.column_stack(
        [0.3 + 0.02 * rng.standard_normal(2000), rng.uniform(-0.08, 0.08, (2000, 2))])).inv().apply(EARTH_NED)
    with pytest.raises(ValueError, match="insufficient excitation.*second direction"):
        fit_vector(straight @ S_GEN.T + B, straight)
    p = orientations(rng, 2000, 5.0).inv().apply(EARTH_NED)
    with pytest.raises(ValueError, match="offset is undetermined"):
        fit_vector(p @ S_GEN.T + B + 30.0 * rng.standard_normal((2000, 3)), p, max_outlier_fraction=1.0)
    with pytest.raises(ValueError, match="implausible soft-iron"):
        fit_vector(np.tile(EARTH_NED, (2000, 1)) + 0.1 * rng.standard_normal((2000, 3)), p)
    m = p @ S_GEN.T + B
    m[77, 2] = np.nan
    with pytest.raises(ValueError, match="non-finite value at sample 77"):
        fit_vector(m, p)
    with pytest.raises(ValueError, match="too few samples: 11"):
        fit_vector(m[:11], p[:11])


def test_fit_vector_level_model_determines_what_a_level_vehicle_can():
    """Hardly any tilt: ``b_z`` and ``S_zz`` enter only as ``b_z + S_zz m_D``; the general model
    refuses, the level model returns everything else and that combination as its ``b_z``."""
    rng = np.random.default_rng(8)
    n = 4000
    s_sym = np.array([[1.05, 0.04, -0.06], [0.04, 0.93, 0.05], [-0.06, 0.05, 1.07]])
    p = orientations(rng, n, 0.02).inv().apply(EARTH_NED)
    m = p @ s_sym.T + B + 0.1 * rng.standard_normal((n, 3))
    with pytest.raises(ValueError, match="third direction.*model 'level'"):
        fit_vector(m, p)
    cal = fit_vector(m, p, model="level")
    assert cal.model == "vector-level" and cal.soft_iron[2, 2] == 1.0
    expected_s = s_sym.copy()
    expected_s[2, 2] = 1.0
    np.testing.assert_allclose(cal.soft_iron, expected_s, atol=0.003)
    np.testing.assert_allclose(cal.soft_iron, cal.soft_iron.T)
    b_eff = B + np.array([0.0, 0.0, (s_sym[2, 2] - 1.0) * EARTH_NED[2]])
    np.testing.assert_allclose(cal.offset, b_eff, atol=0.1)
    assert abs(cal.offset[2] - B[2]) > 2.0  # it is not b_z itself
    # What the heading needs is exact: the calibrated field's heading at level is the true one.
    yaw = np.linspace(0, 6 * np.pi, n)
    level = p[np.abs(yaw % (2 * np.pi) - np.pi) < 3.0]
    h = cal.apply(level @ s_sym.T + B)
    np.testing.assert_allclose(wrap(np.arctan2(h[:, 1], h[:, 0]) - np.arctan2(level[:, 1], level[:, 0])), 0.0,
                               atol=0.002)
    # An attitude error of 0.3 deg in tilt (slowly varying) barely moves it.
    e = np.column_stack([yaw, rng.uniform(-1, 1, (n, 2)) * 0.02 * DEG])
    e_bad = e + np.column_stack([np.zeros(n), 0.3 * DEG * np.sin(yaw / 3)[:, None] * [1.0, -1.0]])
    true_p = Rotation.from_euler("ZYX", e).inv().apply(EARTH_NED)
    noisy = fit_vector(true_p @ s_sym.T + B + 0.1 * rng.standard_normal((n, 3)),
                       Rotation.from_euler("ZYX", e_bad).inv().apply(EARTH_NED), model="level")
    assert np.linalg.norm(noisy.offset - b_eff) < 0.05 * np.linalg.norm(B)
    with pytest.raises(ValueError, match="vector model must be one of"):
        fit_vector(m, p, model="diag")


def test_vector_artefact_round_trip_and_estimate_applies_it(tmp_path):
    rng = np.random.default_rng(5)
    p = orientations(rng, 1000, 5.0).inv().apply(EARTH_NED)
    cal = fit_vector(p @ S_GEN.T + B + 0.1 * rng.standard_normal((1000, 3)), p, t=np.arange(1000.0),
                     source="drive", reference="truth")
    path = tmp_path / "vector.json"
    cal.to_json(path)
    back = load_calibration(path)
    assert isinstance(back, VectorCalibration)
    np.testing.assert_array_equal(back.correction, cal.correction)
    assert back.conditioning == cal.conditioning and back.reference == "truth" and back.span == cal.span
    assert json.loads(path.read_text())["kind"] == "vector"
    log = SensorLog()
    log.add("mag", np.arange(10.0), p[:10] @ S_GEN.T + B)
    out = apply_calibration(log, back)
    np.testing.assert_allclose(out["mag"].data, (log["mag"].data - back.offset) @ back.correction.T)


def test_screen_field_removes_a_switched_load_and_its_hold():
    rng = np.random.default_rng(6)
    n, rate = 6000, 100.0
    t = np.arange(n) / rate
    p = orientations(rng, n, 5.0).inv().apply(EARTH_NED)
    m = p @ S_GEN.T + B + 0.1 * rng.standard_normal((n, 3))
    cal = fit_vector(m, p)
    # A 4 uT body-fixed load on from 20 s to 30 s, along the field (norm +8 %) most of the time.
    load = (t >= 20.0) & (t < 30.0)
    m_load = m.copy()
    m_load[load] += S_GEN @ (4.0 * EARTH_NED / np.linalg.norm(EARTH_NED))
    log = SensorLog(meta={"source": "synthetic"})
    log.add("mag", t, m_load)
    out = screen_field(log, cal, max_dev_pct=0.5, window_s=1.0, hold_s=5.0)
    kept = np.isin(t, out["mag"].t)
    # Removed: the load (less the half window before its smoothed norm crosses) and 5 s after.
    removed = ~kept
    assert np.all(removed[(t >= 20.5) & (t < 35.0)])
    assert np.all(kept[(t < 19.0) | (t > 36.0)])
    np.testing.assert_allclose(out["mag"].data, cal.apply(m_load[kept]))
    assert out.meta["mag_screened"]["removed"] == int(removed.sum())


# ------------------------------------------------------------- the study on simulated car drives

PAIRS = (1000, 1001, 1002)  # vehicle v: calibration seed 2v, evaluation seed 2v+1
DURATION_S = 600.0  # half a drive keeps 11-12 of 12 heading sectors


@pytest.fixture(scope="module")
def drives() -> dict[int, tuple[SensorLog, SensorLog]]:
    return {v: (simulate("car", 2 * v, vehicle_seed=v, duration_s=DURATION_S),
                simulate("car", 2 * v + 1, vehicle_seed=v, duration_s=DURATION_S)) for v in PAIRS}


def clean_rms_deg(log: SensorLog, cal) -> float:
    t, e = heading_errors(log, cal)
    keep = np.ones(len(t), dtype=bool)
    for a, b in log.meta["mag_disturbance_intervals_s"]:
        keep &= ~((t >= a) & (t <= b))
    return math.degrees(math.sqrt(np.mean(e[keep] ** 2)))


def test_heading_errors_is_the_truth_based_error(drives):
    cal_log, _ = drives[PAIRS[0]]
    t, e = heading_errors(cal_log)
    # Independent: (6) is the field in the levelled, yawed frame, Rz(yaw)^T C_b^n m (scipy).
    r = scipy_quat(cal_log["ref"].data)
    yaw = r.as_euler("ZYX")[:, 0]
    level = Rotation.from_euler("Z", yaw[:, None]).inv().apply(r.apply(cal_log["mag"].data))
    psi = np.arctan2(-level[:, 1], level[:, 0])
    ref = wrap(yaw - math.radians(cal_log.meta["declination_deg"]) - psi)
    np.testing.assert_allclose(wrap(e - ref), 0.0, atol=1e-9)
    assert np.array_equal(t, cal_log["mag"].t)


def wrap(a: np.ndarray) -> np.ndarray:
    return np.angle(np.exp(1j * a))


def test_calibration_split_meets_the_targets(drives):
    for v, (cal_log, ev_log) in drives.items():
        harmonic = calibrate_harmonic(cal_log, "gps", min_speed=5.0, roll_pitch="ref")
        vector = calibrate_vector(cal_log, "ref")
        with pytest.raises(LogError, match="cover too little of the sphere"):
            calibrate_ellipsoid(cal_log, "auto", level_fallback=False)
        raw, h, vec = (clean_rms_deg(ev_log, c) for c in (None, harmonic, vector))
        assert raw > 10.0, v  # the distortion is real
        assert h < 3.0, v
        assert vec < 1.0, v
        hard, soft = np.array(cal_log.meta["hard_iron_uT"]), np.array(cal_log.meta["soft_iron"])
        assert np.linalg.norm(vector.offset - hard) < 0.05 * np.linalg.norm(hard), v
        assert np.linalg.norm(vector.soft_iron - soft) < 0.05 * np.linalg.norm(soft - np.eye(3)), v
        # The artefact says what the reference was.
        assert "GPS course" in harmonic.span.source and "declination 5.839" in harmonic.span.source


def test_centred_harmonic_removes_the_hard_iron_first(drives, tmp_path):
    """The centred method needs no reference attitude (GPS course, levelled accelerometer); it
    removes the horizontal hard iron and the effective vertical offset, which the paper's five
    terms cannot represent (higher harmonics, tilt term)."""
    for v, (cal_log, ev_log) in drives.items():
        paper = calibrate_harmonic(cal_log, "gps", roll_pitch="accel")
        cal = calibrate_harmonic(cal_log, "gps", roll_pitch="accel", centre="gps")
        hard, soft = np.array(cal_log.meta["hard_iron_uT"]), np.array(cal_log.meta["soft_iron"])
        b_eff = hard + np.array([0.0, 0.0, (soft[2, 2] - 1.0) * cal_log.meta["earth_field_ned_uT"][2]])
        # From the 1 Hz GPS course and the levelled accelerometer of half a drive: within 10 %
        # (the harmonic terms take up the rest; the EKF attitude recovers it within 1 %).
        assert np.linalg.norm(cal.offset - b_eff) < 0.10 * np.linalg.norm(hard), v
        assert np.all(paper.offset == 0.0) and "centred" in cal.span.source
        c, p = clean_rms_deg(ev_log, cal), clean_rms_deg(ev_log, paper)
        assert c < 1.5 and c < 0.7 * p, (v, c, p)
    path = tmp_path / "c.json"
    cal.to_json(path)
    back = load_calibration(path)
    np.testing.assert_array_equal(back.offset, cal.offset)
    # An artefact of the paper's method written before the offset existed still loads.
    doc = json.loads(path.read_text())
    del doc["model"]["offset_uT"]
    path.write_text(json.dumps(doc))
    assert np.all(load_calibration(path).offset == 0.0)
    out = apply_calibration(ev_log, cal)
    np.testing.assert_allclose(out["mag"].data, ev_log["mag"].data - cal.offset)
    assert apply_calibration(ev_log, paper) is ev_log


def test_field_calibrations_turn_on_the_field_gate(drives):
    from mpo_ahrs.estimate import FIELD_GATE, calibration_settings, make_estimator

    cal_log, _ = drives[PAIRS[0]]
    vector = calibrate_vector(cal_log, "ref")
    harmonic = calibrate_harmonic(cal_log, "gps")
    for est in ("ekf", "mpo"):
        s = make_estimator(est, cal_log.meta, calibration_settings(vector, est, gps=True)).settings()
        assert all(s[k] == v for k, v in FIELD_GATE.items()), est
        assert make_estimator(est, cal_log.meta, calibration_settings(harmonic, est)).settings()["mag_rejection"] is False
    assert make_estimator("ekf", {}).settings()["mag_rejection"] is False
    # The error-state filters keep their own disturbance settings.
    assert "mag_rejection" not in calibration_settings(vector, "eskf")


def test_online_harmonic_converges_to_the_batch_fit_while_driving(drives):
    cal_log, _ = drives[PAIRS[0]]
    d = harmonic_data(cal_log, "gps", 5.0, "ref")
    batch = fit_harmonic(d.psi_hat, d.psi_ref)
    rls = HarmonicRls()
    statuses = np.array(rls.update_many(d.psi_hat, d.psi_ref))
    first = int(np.argmax(statuses != "insufficient_excitation"))
    assert first > 10 and np.all(statuses[:first] == "insufficient_excitation")
    # The coverage test recomputed as the drive goes: wherever it fails, the status says so.
    passes = coverage_passes(d.psi_hat, rls.config["lam"])
    assert passes[first] and not passes[0]
    assert np.all(statuses[~passes] == "insufficient_excitation")
    # Before: no coefficients were published; replay to the first passing update and check.
    replay = HarmonicRls()
    replay.update_many(d.psi_hat[:first], d.psi_ref[:first])
    assert replay.coefficients is None and replay.status == "insufficient_excitation"
    grid = np.linspace(0, 2 * np.pi, 361)
    reg = np.column_stack([np.ones_like(grid), np.sin(grid), np.cos(grid), np.sin(2 * grid), np.cos(2 * grid)])
    diff = reg @ (rls.coefficients - batch.coefficients)
    assert np.max(np.abs(diff)) < 0.5 * DEG
    assert statuses[-1] in ("updating", "converged")


def coverage_passes(psi: np.ndarray, lam: float) -> np.ndarray:
    """After each sample: >= 8 of 12 30-degree sectors hold >= 3 forgotten samples and no circular
    run of empty sectors exceeds 90 degrees."""
    w = np.zeros(12)
    out = np.zeros(len(psi), dtype=bool)
    for k, p in enumerate(psi):
        w *= lam
        w[int(p // (30 * DEG)) % 12] += 1.0
        occ = w >= 3.0
        run = best = 0
        for o in np.r_[occ, occ]:
            run = 0 if o else run + 1
            best = max(best, run)
        out[k] = occ.sum() >= 8 and min(best, 12) * 30 <= 90
    return out


def subset(log: SensorLog, keep: np.ndarray) -> SensorLog:
    out = SensorLog(meta=dict(log.meta))
    out.add("mag", log["mag"].t[keep], log["mag"].data[keep])
    out.add("ref", log["ref"].t[keep], log["ref"].data[keep])
    return out


def test_poor_drives_are_refused_clearly(drives):
    cal_log, _ = drives[PAIRS[1]]
    yaw = scipy_quat(cal_log["ref"].data).as_euler("ZYX")[:, 0]
    t = cal_log["mag"].t
    # The first 30 s: at rest (a "straight drive" of one heading).
    still = subset(cal_log, t < 30.0)
    with pytest.raises(LogError, match="insufficient heading excitation: 1 of 12"):
        calibrate_harmonic(still, "ref")
    with pytest.raises(LogError, match="insufficient excitation"):
        calibrate_vector(still)
    rls = HarmonicRls()
    d = harmonic_data(still, "ref")
    assert set(rls.update_many(d.psi_hat, d.psi_ref)) == {"insufficient_excitation"}
    assert rls.coefficients is None
    # Fewer than five distinct headings: only the samples within 3 deg of four headings.
    near = np.zeros(len(t), dtype=bool)
    for h in (10.0, 100.0, 190.0, 280.0):
        near |= np.abs(wrap(yaw - h * DEG)) < 3 * DEG
    with pytest.raises(LogError, match=r"insufficient heading excitation: [1-4] of 12"):
        calibrate_harmonic(subset(cal_log, near), "ref")
    # A constant (stuck) field.
    stuck = subset(cal_log, np.ones(len(t), dtype=bool))
    stuck.add("mag", t, np.tile(cal_log["mag"].data[0], (len(t), 1)))
    # (its tilt-compensated heading moves only with the roll and pitch)
    with pytest.raises(LogError, match="insufficient heading excitation: [12] of 12"):
        calibrate_harmonic(stuck, "ref")
    with pytest.raises(LogError, match="implausible soft-iron"):
        calibrate_vector(stuck)
    # NaNs in the field.
    bad = subset(cal_log, np.ones(len(t), dtype=bool))
    m = cal_log["mag"].data.copy()
    m[1234, 0] = np.nan
    bad.add("mag", t, m)
    for fit in (lambda: calibrate_harmonic(bad, "ref"), lambda: calibrate_vector(bad),
                lambda: calibrate_ellipsoid(bad)):
        with pytest.raises(LogError, match="non-finite value at sample 1234"):
            fit()
    with pytest.raises(LogError, match="non-empty 'gps' stream"):
        calibrate_harmonic(still, "gps")


def test_cli_calibrate(drives, tmp_path, capsys):
    cal_log, ev_log = drives[PAIRS[2]]
    path = tmp_path / "drive.h5"
    write_log(cal_log, path)
    out, plots = tmp_path / "h.json", tmp_path / "plots"
    assert main(["calibrate", "harmonic", str(path), "-o", str(out), "--plots", str(plots)]) == 0
    text = capsys.readouterr().out
    assert "coefficients (deg)" in text and "deg after" in text and "sectors" in text
    cal = load_calibration(out)
    np.testing.assert_allclose(cal.coefficients, calibrate_harmonic(cal_log).coefficients, atol=1e-5)
    assert sorted(p.name for p in plots.iterdir()) == ["harmonic_error_vs_heading.png", "harmonic_error_vs_time.png",
                                                        "harmonic_residual_vs_pitch.png"]
    assert main(["calibrate", "vector", str(path), "-o", str(tmp_path / "v.json"), "--plots", str(plots)]) == 0
    assert "predicted 1-sigma" in capsys.readouterr().out and (plots / "vector_field_clouds.png").exists()
    assert main(["calibrate", "harmonic", str(path), "-o", str(tmp_path / "c.json"), "--centre", "gps"]) == 0
    assert "centred: field offset" in capsys.readouterr().out
    np.testing.assert_allclose(load_calibration(tmp_path / "c.json").offset,
                               calibrate_harmonic(cal_log, centre="gps").offset, atol=1e-9)
    assert main(["calibrate", "vector", str(path), "-o", str(tmp_path / "l.json"), "--model", "level"]) == 0
    assert load_calibration(tmp_path / "l.json").model == "vector-level"
    capsys.readouterr()
    assert main(["calibrate", "ellipsoid", str(path), "-o", str(tmp_path / "e.json"), "--model", "eye"]) == 2
    assert "cover too little of the sphere" in capsys.readouterr().err
    assert not (tmp_path / "e.json").exists()
    assert main(["calibrate", "harmonic", str(path), "-o", str(out), "--reference", "gps",
                 "--min-speed", "1000"]) == 2
    assert "min_speed = 1000 m/s (command line: --min-speed)" in capsys.readouterr().err


def test_mpo_weighs_a_harmonic_heading_less_on_an_aircraft(drives):
    """Only the MPO, only on an aircraft and only with the heading-only (harmonic) calibration;
    the field calibrations and the car keep the default heading weight."""
    from mpo_ahrs.estimate import MPO_HARMONIC_FLIGHT_HEADING_NOISE, calibration_settings, make_estimator

    cal_log, _ = drives[PAIRS[0]]
    harmonic, vector = calibrate_harmonic(cal_log, "gps"), calibrate_vector(cal_log, "ref")
    default = make_estimator("mpo", {}).settings()["heading_noise"]
    flight, car = {**cal_log.meta, "vehicle": "flight"}, {**cal_log.meta, "vehicle": "car"}

    def weight(est, cal, meta):
        return make_estimator(est, meta, calibration_settings(cal, est, meta)).settings()["heading_noise"]

    assert weight("mpo", harmonic, flight) == MPO_HARMONIC_FLIGHT_HEADING_NOISE != default
    assert weight("mpo", harmonic, car) == weight("mpo", vector, flight) == weight("mpo", None, flight) == default
    assert weight("ekf", harmonic, flight) == make_estimator("ekf", {}).settings()["heading_noise"]
