"""Magnetometer calibration: the Rust core through the bindings, checked against independent
numpy/scipy computations, and the JSON artefacts."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from scipy.optimize import least_squares
from scipy.spatial.transform import Rotation

from mpo_ahrs import magcal
from mpo_ahrs.magcal import (
    CalibrationError,
    EllipsoidCalibration,
    HarmonicCalibration,
    HarmonicRls,
    fit_ellipsoid,
    fit_harmonic,
    load_calibration,
)

DEG = math.pi / 180.0
TRUE_COEF = np.array([0.2153, 0.1001, -0.2616, 0.0725, -0.0400])  # the paper's (56) plus an E
EARTH_NED = np.array([26.4, 2.7, 39.9])  # uT, docs/simulator.md site
SOFT = np.array([[1.06, 0.05, -0.03], [0.05, 0.95, 0.07], [-0.03, 0.07, 1.02]])
HARD = np.array([12.0, -8.5, 17.0])


def regressors(psi: np.ndarray) -> np.ndarray:
    return np.column_stack([np.ones_like(psi), np.sin(psi), np.cos(psi), np.sin(2 * psi), np.cos(2 * psi)])


def wrap_pi(a: np.ndarray) -> np.ndarray:
    """To (-pi, pi]."""
    return np.pi - np.mod(np.pi - a, 2 * np.pi)


def swing(rng: np.random.Generator, n: int, turns: float, noise: float) -> tuple[np.ndarray, np.ndarray]:
    s = np.arange(n) / n
    psi_hat = np.mod(2 * np.pi * turns * s + 0.7 * np.sin(2 * np.pi * 5 * s) + 1.0, 2 * np.pi)
    psi_ref = np.mod(psi_hat + regressors(psi_hat) @ TRUE_COEF + noise * rng.standard_normal(n), 2 * np.pi)
    return psi_hat, psi_ref


# ------------------------------------------------------------------------------------- harmonic


def test_harmonic_fit_matches_numpy_least_squares():
    rng = np.random.default_rng(1)
    psi_hat, psi_ref = swing(rng, 3000, 3.3, 1.5 * DEG)
    t = np.arange(3000) * 0.1 + 50.0
    cal = fit_harmonic(psi_hat, psi_ref, t=t, source="synthetic swing")

    # Independent: numpy least squares on the wrapped error (9) with the rows (10).
    y = wrap_pi(psi_ref - psi_hat)
    ref, *_ = np.linalg.lstsq(regressors(psi_hat), y, rcond=None)
    np.testing.assert_allclose(cal.coefficients, ref, rtol=0, atol=1e-10)
    resid = y - regressors(psi_hat) @ ref
    assert cal.rms_residual == pytest.approx(np.sqrt(np.mean(resid**2)), rel=1e-9)
    assert cal.rms_before == pytest.approx(np.sqrt(np.mean(y**2)), rel=1e-12)
    # Recovers the simulated distortion within 4 sigma of sigma*sqrt(2/n).
    assert np.all(np.abs(cal.coefficients - TRUE_COEF) < 4 * 1.5 * DEG * np.sqrt(2 / 3000))

    # Coverage: 30-degree sectors with at least 3 samples, counted by numpy.
    counts = np.bincount((psi_hat // (30 * DEG)).astype(int), minlength=12)
    assert cal.span.coverage["sectors"] == np.count_nonzero(counts >= 3) == 12
    assert (cal.span.t_start, cal.span.t_end, cal.span.n_samples) == (50.0, t[-1], 3000)
    # Normalised condition number, by numpy.
    h = regressors(psi_hat)
    assert cal.span.coverage["cond"] == pytest.approx(np.linalg.cond(h / np.linalg.norm(h, axis=0)), rel=1e-9)

    # (15), wrapped to [0, 2 pi).
    grid = np.linspace(-3 * np.pi, 3 * np.pi, 101)
    out = cal.apply(grid)
    np.testing.assert_allclose(out, np.mod(grid + regressors(grid) @ cal.coefficients, 2 * np.pi), atol=1e-12)
    assert np.all((out >= 0) & (out < 2 * np.pi))
    np.testing.assert_allclose(cal.correction(grid), regressors(grid) @ cal.coefficients, atol=1e-14)


@pytest.mark.parametrize(
    "case, message",
    [
        ("straight", "insufficient heading excitation: 1 of 12"),
        ("four_headings", "insufficient heading excitation: 4 of 12"),
        ("half_circle", "largest empty arc 180 deg"),
        ("constant_field", "insufficient heading excitation: 1 of 12"),
        ("nan", "non-finite value at sample 17"),
        ("too_few", "too few samples: 4 given"),
    ],
)
def test_harmonic_fit_refuses_poor_data(case: str, message: str):
    rng = np.random.default_rng(2)
    n = 400
    if case == "straight":
        psi_hat = 0.8 + 0.01 * rng.standard_normal(n)
        psi_ref = psi_hat + 0.1
    elif case == "four_headings":
        psi_hat = (np.arange(n) % 4) * np.pi / 2
        psi_ref = psi_hat + 0.1
    elif case == "half_circle":
        psi_hat = np.linspace(0, np.pi, n, endpoint=False)
        psi_ref = psi_hat.copy()
    elif case == "constant_field":
        psi_hat = np.full(n, 1.2)
        psi_ref = np.arange(n) * 0.05
    elif case == "nan":
        psi_hat, psi_ref = swing(rng, n, 2.0, 0.01)
        psi_hat[17] = np.nan
    else:
        psi_hat, psi_ref = np.arange(4.0), np.arange(4.0)
    with pytest.raises(ValueError, match=message):
        fit_harmonic(psi_hat, psi_ref)


def test_harmonic_rls_statuses_and_batch_equivalence():
    rng = np.random.default_rng(3)
    psi_hat, psi_ref = swing(rng, 2000, 3.0, 1.0 * DEG)
    # No forgetting: recursive least squares is the batch solution.
    rls = HarmonicRls(lam=1.0, ridge=1e-12)
    rls.update_many(psi_hat, psi_ref)
    np.testing.assert_allclose(rls.coefficients, fit_harmonic(psi_hat, psi_ref).coefficients, atol=1e-9)

    # Default forgetting: insufficient until 8 sectors seen, then publishes, then converges.
    rls = HarmonicRls()
    assert rls.coefficients is None and rls.status == "insufficient_excitation"
    statuses = np.array(rls.update_many(psi_hat, psi_ref))
    first = int(np.argmax(statuses != "insufficient_excitation"))
    assert np.all(statuses[:first] == "insufficient_excitation")
    assert np.all(np.isin(statuses[first:], ["updating", "converged"]))
    seen = np.count_nonzero(np.bincount((psi_hat[: first + 1] // (30 * DEG)).astype(int), minlength=12) >= 3)
    assert seen >= 8
    assert statuses[-1] == "converged"
    grid = np.linspace(0, 2 * np.pi, 361)
    diff = regressors(grid) @ (rls.coefficients - fit_harmonic(psi_hat, psi_ref).coefficients)
    assert np.max(np.abs(diff)) < 0.5 * DEG
    assert rls.apply(1.0) == pytest.approx(np.mod(1.0 + regressors(np.array([1.0]))[0] @ rls.coefficients, 2 * np.pi))
    # NaN is refused and changes nothing.
    before = rls.coefficients.copy()
    assert rls.update(float("nan"), 0.0) == "non_finite"
    np.testing.assert_array_equal(rls.coefficients, before)
    assert rls.config["lam"] == 0.9995
    with pytest.raises(ValueError, match="lambda"):
        HarmonicRls(lam=1.5)


# ------------------------------------------------------------------------------------ ellipsoid


def cloud(rng: np.random.Generator, n: int, soft: np.ndarray, hard: np.ndarray, noise: float) -> np.ndarray:
    """m = S C_n^b h_n + b + noise over uniformly random orientations."""
    r = Rotation.random(n, random_state=rng)
    return r.inv().apply(EARTH_NED) @ soft.T + hard + noise * rng.standard_normal((n, 3))


def numpy_ellipsoid(m: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Independent reference: general quadric by SVD (no trace constraint), then scipy least
    squares of the first-order distance to the ellipsoid, (|U d| - 1) / |U e| with d = m - b,
    e = U d / |U d| and symmetric U. Returns (U, b)."""
    c = m.mean(axis=0)
    s = np.sqrt(np.mean(np.sum((m - c) ** 2, axis=1)))
    p = (m - c) / s
    x, y, z = p.T
    design = np.column_stack([x * x, y * y, z * z, 2 * x * y, 2 * x * z, 2 * y * z, 2 * x, 2 * y, 2 * z, np.ones_like(x)])
    v = np.linalg.svd(design)[2][-1]
    a = np.array([[v[0], v[3], v[4]], [v[3], v[1], v[5]], [v[4], v[5], v[2]]])
    if np.trace(a) < 0:
        a, v = -a, -v
    centre = -np.linalg.solve(a, v[6:9])
    k = centre @ a @ centre - v[9]
    w, q = np.linalg.eigh(a / k)
    u0 = q @ np.diag(np.sqrt(w)) @ q.T / s
    b0 = c + s * centre

    iu = np.triu_indices(3)

    def unpack(th: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        u = np.zeros((3, 3))
        u[iu] = th[:6]
        return u + np.triu(u, 1).T, th[6:]

    def resid(th: np.ndarray) -> np.ndarray:
        u, b = unpack(th)
        v = (m - b) @ u.T
        n = np.linalg.norm(v, axis=1)
        return (n - 1.0) / np.linalg.norm((v / n[:, None]) @ u.T, axis=1)

    sol = least_squares(resid, np.concatenate([u0[iu], b0]), xtol=1e-15, ftol=1e-15, gtol=1e-15)
    return unpack(sol.x)


def test_ellipsoid_fit_matches_independent_numpy_fit():
    rng = np.random.default_rng(10)
    m = cloud(rng, 1500, SOFT, HARD, 0.125)
    strength = float(np.linalg.norm(EARTH_NED))
    cal = fit_ellipsoid(m, "sym", robust=False, expected_strength=strength, source="synthetic")
    u_ref, b_ref = numpy_ellipsoid(m)
    np.testing.assert_allclose(cal.offset, b_ref, atol=1e-6)
    np.testing.assert_allclose(cal.correction, u_ref * strength, atol=1e-7)
    # And both recover the simulated distortion within 1 % of its size.
    assert np.linalg.norm(cal.offset - HARD) < 0.01 * np.linalg.norm(HARD)
    assert np.linalg.norm(cal.soft_iron - SOFT) < 0.01 * np.linalg.norm(SOFT)
    np.testing.assert_allclose(cal.soft_iron @ cal.correction, np.eye(3), atol=1e-12)
    np.testing.assert_allclose(cal.correction, cal.correction.T, atol=1e-15)

    # Fitness figures, recomputed: norm spread before/after against the strength, in percent.
    h = cal.apply(m)
    rel = np.linalg.norm(h, axis=1) / strength - 1
    assert cal.after["rms_pct"] == pytest.approx(100 * np.sqrt(np.mean(rel**2)), rel=1e-9)
    assert cal.after["max_pct"] == pytest.approx(100 * np.max(np.abs(rel)), rel=1e-9)
    raw = np.linalg.norm(m, axis=1) / strength
    assert cal.before["std_pct"] == pytest.approx(100 * np.std(raw), rel=1e-9)
    assert cal.after["rms_pct"] < 0.4 < 10 < cal.before["rms_pct"]
    assert cal.span.coverage["spread_ratio"] > 0.7  # an ellipsoid, not a sphere
    # Coverage: smallest principal std of the calibrated field over the strength (full sphere 0.577).
    cov_ref = np.sqrt(np.linalg.eigvalsh(np.cov(h.T, bias=True))[0]) / strength
    assert cal.span.coverage["coverage"] == pytest.approx(cov_ref, rel=1e-9)
    assert cov_ref > 0.5


def test_ellipsoid_robust_and_models():
    rng = np.random.default_rng(11)
    m = cloud(rng, 2000, SOFT, HARD, 0.125)
    bad = rng.choice(2000, 100, replace=False)
    m[bad] += rng.uniform(5, 15, (100, 1)) * (m[bad] - HARD) / np.linalg.norm(m[bad] - HARD, axis=1, keepdims=True)
    strength = float(np.linalg.norm(EARTH_NED))
    cal = fit_ellipsoid(m, "sym", expected_strength=strength)
    assert np.linalg.norm(cal.offset - HARD) < 0.01 * np.linalg.norm(HARD)
    assert np.linalg.norm(cal.soft_iron - SOFT) < 0.01 * np.linalg.norm(SOFT)
    assert 1850 < cal.n_inliers <= 1900
    # The automatic choice takes the full model for this well-spread cloud, the sphere for few.
    assert fit_ellipsoid(m, "auto").model == "sym"
    assert fit_ellipsoid(m[:30], "auto").model == "eye"
    eye = fit_ellipsoid(m, "eye")
    np.testing.assert_array_equal(eye.correction, np.eye(3))
    with pytest.raises(ValueError, match="model must be"):
        fit_ellipsoid(m, "full")


def test_ellipsoid_refuses_degenerate_data():
    rng = np.random.default_rng(12)
    yaw = Rotation.from_euler("z", np.linspace(0, 4 * np.pi, 500)[:, None])
    planar = yaw.inv().apply(EARTH_NED) + HARD + 0.125 * rng.standard_normal((500, 3))
    with pytest.raises(magcal.CoverageError, match="degenerate field samples"):
        fit_ellipsoid(planar, "sym")
    # A stationary sensor (the field plus noise) and a car that hardly pitches or rolls.
    blob = EARTH_NED + rng.standard_normal((500, 3))
    with pytest.raises(ValueError, match="do not lie on an ellipsoid") as refused:
        fit_ellipsoid(blob, "auto")
    assert not isinstance(refused.value, magcal.CoverageError)  # bad data, not too little motion
    tilt = Rotation.from_euler("ZYX", np.column_stack([np.linspace(0, 8 * np.pi, 2000),
                                                       np.radians(4) * np.sin(np.arange(2000) * 0.01),
                                                       np.radians(4) * np.sin(np.arange(2000) * 0.017)]))
    flat = tilt.inv().apply(EARTH_NED) @ SOFT.T + HARD + 0.125 * rng.standard_normal((2000, 3))
    with pytest.raises(magcal.CoverageError, match="cover too little of the sphere"):
        fit_ellipsoid(flat, "eye")
    with pytest.raises(ValueError, match="cover too little of the sphere|implausible soft-iron"):
        fit_ellipsoid(flat, "sym")
    with pytest.raises(ValueError, match="too few samples: 8 given, at least 9"):
        fit_ellipsoid(cloud(rng, 8, SOFT, HARD, 0.0), "sym")
    m = cloud(rng, 100, SOFT, HARD, 0.1)
    m[42, 1] = np.inf
    with pytest.raises(ValueError, match="non-finite value at sample 42"):
        fit_ellipsoid(m, "sym")
    with pytest.raises(ValueError, match="shape"):
        fit_ellipsoid(m[:, :2])


# ------------------------------------------------------------------------------------ artefacts


def test_artefacts_round_trip(tmp_path):
    rng = np.random.default_rng(20)
    psi_hat, psi_ref = swing(rng, 1000, 2.0, 1.0 * DEG)
    hcal = fit_harmonic(psi_hat, psi_ref, t=np.arange(1000.0), source="drive A")
    hpath = tmp_path / "harmonic.json"
    hcal.to_json(hpath)
    back = load_calibration(hpath)
    assert isinstance(back, HarmonicCalibration)
    np.testing.assert_array_equal(back.coefficients, hcal.coefficients)
    assert back.span == hcal.span and back.limits == hcal.limits
    np.testing.assert_array_equal(back.apply(psi_hat), hcal.apply(psi_hat))

    m = cloud(rng, 500, SOFT, HARD, 0.1)
    ecal = fit_ellipsoid(m, "sym", t=np.linspace(0, 60, 500), source="drive B")
    epath = tmp_path / "ellipsoid.json"
    ecal.to_json(epath)
    back = EllipsoidCalibration.from_json(epath)
    assert isinstance(load_calibration(epath), EllipsoidCalibration)
    np.testing.assert_array_equal(back.correction, ecal.correction)
    np.testing.assert_array_equal(back.offset, ecal.offset)
    assert back.span.t_end == 60.0 and back.span.source == "drive B" and back.after == ecal.after
    np.testing.assert_allclose(back.apply(m), (m - ecal.offset) @ ecal.correction.T)
    doc = json.loads(epath.read_text())
    assert doc["kind"] == "ellipsoid" and doc["format"] == magcal.FORMAT

    # Broken artefacts name the file and the field.
    with pytest.raises(CalibrationError, match="kind 'ellipsoid', expected 'harmonic'"):
        HarmonicCalibration.from_json(epath)
    doc["model"]["correction"] = [[1, 0], [0, 1]]
    epath.write_text(json.dumps(doc))
    with pytest.raises(CalibrationError, match=r"ellipsoid.json: field 'model.correction' has shape"):
        load_calibration(epath)
    del doc["model"]["offset_uT"]
    epath.write_text(json.dumps(doc))
    with pytest.raises(CalibrationError, match="missing field 'offset_uT'"):
        load_calibration(epath)
    hdoc = json.loads(hpath.read_text())
    hdoc["model"]["coefficients_rad"][2] = None
    hpath.write_text(json.dumps(hdoc))
    with pytest.raises(CalibrationError, match="non-finite"):
        load_calibration(hpath)
    (tmp_path / "other.json").write_text("{}")
    with pytest.raises(CalibrationError, match="not an mpo-ahrs-magcal artefact"):
        load_calibration(tmp_path / "other.json")
