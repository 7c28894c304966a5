//! Python bindings of the magnetometer calibration (`mpo_ahrs_core::calib`): the harmonic
//! (swinging) heading-error fit, batch and recursive, and the ellipsoid fit of raw field samples.
//! Every refusal of the core becomes a `ValueError` carrying the core's explanation.

use numpy::ndarray::Array2;
use numpy::{IntoPyArray, PyArray1, PyReadonlyArray1, PyReadonlyArray2, PyUntypedArrayMethods};
use pyo3::exceptions::PyValueError;
use pyo3::prelude::*;
use pyo3::types::PyDict;

use mpo_ahrs_core::calib::ellipsoid::{
    choose_model, fit_ellipsoid, fit_ellipsoid_auto, spread_ratio, EllipsoidFit, EllipsoidModel, EllipsoidOptions, FieldCalibration,
    NormStats,
};
use mpo_ahrs_core::calib::harmonic::{
    fit_harmonic, harmonic_apply, harmonic_correction, heading_coverage, Excitation, ExcitationLimits, HarmonicRls as CoreRls,
    RlsConfig, RlsStatus,
};
use mpo_ahrs_core::calib::level::{fit_ellipsoid_level, LevelOptions};
use mpo_ahrs_core::calib::robust::RobustOptions;
use mpo_ahrs_core::calib::vector::{fit_vector, VectorModel, VectorOptions};
use mpo_ahrs_core::calib::CalError;
use nalgebra::Matrix3;

pyo3::create_exception!(
    _core,
    CoverageError,
    PyValueError,
    "A calibration refused because the samples do not spread enough (planar data, too little of \
     the sphere): more motion, or a model that needs less of it, can succeed where this failed."
);

fn cal_err(what: &str, e: CalError) -> PyErr {
    let msg = format!("{what}: {e}");
    match e {
        CalError::PoorCoverage { .. } | CalError::Degenerate { .. } => CoverageError::new_err(msg),
        _ => PyValueError::new_err(msg),
    }
}

fn vec1(a: &PyReadonlyArray1<'_, f64>) -> Vec<f64> {
    a.as_array().iter().copied().collect()
}

/// (n, 3) float array → rows.
fn rows3(name: &str, a: &PyReadonlyArray2<'_, f64>) -> PyResult<Vec<[f64; 3]>> {
    let shape = a.shape();
    if shape[1] != 3 {
        return Err(PyValueError::new_err(format!(
            "{name} must have shape (n, 3), got ({}, {})",
            shape[0], shape[1]
        )));
    }
    Ok(a.as_array().rows().into_iter().map(|r| [r[0], r[1], r[2]]).collect())
}

fn coef5(c: &PyReadonlyArray1<'_, f64>) -> PyResult<[f64; 5]> {
    let v = vec1(c);
    let arr: [f64; 5] = v
        .as_slice()
        .try_into()
        .map_err(|_| PyValueError::new_err(format!("coefficients must be 5 numbers [A, B, C, D, E], got {}", v.len())))?;
    if arr.iter().any(|x| !x.is_finite()) {
        return Err(PyValueError::new_err(format!("coefficients must be finite, got {arr:?}")));
    }
    Ok(arr)
}

fn limits_from(
    min_sectors: Option<usize>,
    max_gap_deg: Option<f64>,
    max_cond: Option<f64>,
    min_sector_weight: Option<f64>,
) -> ExcitationLimits {
    let d = ExcitationLimits::default();
    ExcitationLimits {
        min_sectors: min_sectors.unwrap_or(d.min_sectors),
        max_gap_deg: max_gap_deg.unwrap_or(d.max_gap_deg),
        max_cond: max_cond.unwrap_or(d.max_cond),
        min_sector_weight: min_sector_weight.unwrap_or(d.min_sector_weight),
    }
}

fn limits_dict<'py>(py: Python<'py>, l: &ExcitationLimits) -> PyResult<Bound<'py, PyDict>> {
    let d = PyDict::new(py);
    d.set_item("min_sectors", l.min_sectors)?;
    d.set_item("max_gap_deg", l.max_gap_deg)?;
    d.set_item("max_cond", l.max_cond)?;
    d.set_item("min_sector_weight", l.min_sector_weight)?;
    Ok(d)
}

fn excitation_dict<'py>(py: Python<'py>, e: &Excitation) -> PyResult<Bound<'py, PyDict>> {
    let d = PyDict::new(py);
    d.set_item("sectors", e.sectors)?;
    d.set_item("largest_gap_deg", e.largest_gap_deg)?;
    d.set_item("cond", e.cond)?;
    Ok(d)
}

/// Harmonic (swinging) calibration by batch least squares: the paper's five-term heading correction.
///
/// psi_hat: tilt-compensated magnetic heading (rad), psi_ref: reference heading (rad), same length.
/// Keyword limits of the excitation test default to the core's (8 of 12 sectors, 90 deg largest
/// empty arc, condition number 10, 3 samples per sector).
/// Returns a dict: coefficients [A, B, C, D, E] (rad), rms_residual and rms_before (rad), n,
/// excitation {sectors, largest_gap_deg, cond}, limits (those used).
/// Raises ValueError on insufficient excitation, non-finite input, too few samples, length mismatch.
#[pyfunction]
#[pyo3(signature = (psi_hat, psi_ref, *, min_sectors=None, max_gap_deg=None, max_cond=None, min_sector_weight=None))]
fn harmonic_fit<'py>(
    py: Python<'py>,
    psi_hat: PyReadonlyArray1<'py, f64>,
    psi_ref: PyReadonlyArray1<'py, f64>,
    min_sectors: Option<usize>,
    max_gap_deg: Option<f64>,
    max_cond: Option<f64>,
    min_sector_weight: Option<f64>,
) -> PyResult<Bound<'py, PyDict>> {
    let limits = limits_from(min_sectors, max_gap_deg, max_cond, min_sector_weight);
    let (h, r) = (vec1(&psi_hat), vec1(&psi_ref));
    let fit = fit_harmonic(&h, &r, &limits).map_err(|e| cal_err("harmonic calibration refused", e))?;
    let d = PyDict::new(py);
    d.set_item("coefficients", PyArray1::from_slice(py, &fit.coefficients))?;
    d.set_item("rms_residual", fit.rms_residual)?;
    d.set_item("rms_before", fit.rms_before)?;
    d.set_item("n", fit.n)?;
    d.set_item("excitation", excitation_dict(py, &fit.excitation)?)?;
    d.set_item("limits", limits_dict(py, &limits)?)?;
    Ok(d)
}

/// Heading coverage of headings `psi` (rad): (occupied 30-degree sectors, largest empty arc in
/// degrees), a sector counting with at least `min_sector_weight` samples; the sector rule of the
/// harmonic fit's excitation test.
#[pyfunction(name = "heading_coverage")]
fn py_heading_coverage(psi: PyReadonlyArray1<'_, f64>, min_sector_weight: f64) -> (usize, f64) {
    heading_coverage(&vec1(&psi), min_sector_weight)
}

/// Heading correction (8) `A + B sin psi + C cos psi + D sin 2psi + E cos 2psi` (rad) at each psi_hat.
#[pyfunction(name = "harmonic_correction")]
fn py_harmonic_correction<'py>(
    py: Python<'py>,
    coefficients: PyReadonlyArray1<'py, f64>,
    psi_hat: PyReadonlyArray1<'py, f64>,
) -> PyResult<Bound<'py, PyArray1<f64>>> {
    let c = coef5(&coefficients)?;
    let out: Vec<f64> = psi_hat.as_array().iter().map(|&p| harmonic_correction(&c, p)).collect();
    Ok(out.into_pyarray(py))
}

/// Calibrated heading (15), wrapped to [0, 2 pi) (rad), at each psi_hat (NaN stays NaN).
#[pyfunction(name = "harmonic_apply")]
fn py_harmonic_apply<'py>(
    py: Python<'py>,
    coefficients: PyReadonlyArray1<'py, f64>,
    psi_hat: PyReadonlyArray1<'py, f64>,
) -> PyResult<Bound<'py, PyArray1<f64>>> {
    let c = coef5(&coefficients)?;
    let out: Vec<f64> = psi_hat.as_array().iter().map(|&p| harmonic_apply(&c, p)).collect();
    Ok(out.into_pyarray(py))
}

fn status_name(s: RlsStatus) -> &'static str {
    match s {
        RlsStatus::NonFinite => "non_finite",
        RlsStatus::InsufficientExcitation { .. } => "insufficient_excitation",
        RlsStatus::Updating => "updating",
        RlsStatus::Converged => "converged",
    }
}

/// Online harmonic calibration: recursive least squares with forgetting factor `lam` per update
/// (default 0.9995, a memory of 2000 updates), Tikhonov `ridge` (default 1e-3), the batch fit's
/// excitation limits, and `converged_sigma` (rad, default 0.2 deg) for the "converged" status.
///
/// `update` returns "non_finite" (sample ignored), "insufficient_excitation", "updating" or
/// "converged". `coefficients` is None until the excitation test has passed once; afterwards the
/// last coefficients published under sufficient excitation.
#[pyclass(name = "HarmonicRls", module = "mpo_ahrs._core")]
pub struct PyHarmonicRls {
    inner: CoreRls,
}

#[pymethods]
impl PyHarmonicRls {
    #[new]
    #[pyo3(signature = (*, lam=None, ridge=None, converged_sigma=None, min_sectors=None, max_gap_deg=None, max_cond=None, min_sector_weight=None))]
    #[allow(clippy::too_many_arguments)]
    fn new(
        lam: Option<f64>,
        ridge: Option<f64>,
        converged_sigma: Option<f64>,
        min_sectors: Option<usize>,
        max_gap_deg: Option<f64>,
        max_cond: Option<f64>,
        min_sector_weight: Option<f64>,
    ) -> PyResult<Self> {
        let d = RlsConfig::default();
        let cfg = RlsConfig {
            lambda: lam.unwrap_or(d.lambda),
            ridge: ridge.unwrap_or(d.ridge),
            converged_sigma: converged_sigma.unwrap_or(d.converged_sigma),
            limits: limits_from(min_sectors, max_gap_deg, max_cond, min_sector_weight),
        };
        Ok(Self { inner: CoreRls::new(cfg).map_err(|e| cal_err("HarmonicRls", e))? })
    }

    /// Add one pair (rad); returns the status name.
    fn update(&mut self, psi_hat: f64, psi_ref: f64) -> &'static str {
        status_name(self.inner.update(psi_hat, psi_ref))
    }

    /// Add pairs in order; returns the status name after each.
    fn update_many(
        &mut self,
        psi_hat: PyReadonlyArray1<'_, f64>,
        psi_ref: PyReadonlyArray1<'_, f64>,
    ) -> PyResult<Vec<&'static str>> {
        let (h, r) = (psi_hat.as_array(), psi_ref.as_array());
        if h.len() != r.len() {
            return Err(cal_err("HarmonicRls.update_many", CalError::LengthMismatch { expected: h.len(), got: r.len() }));
        }
        Ok(h.iter().zip(r.iter()).map(|(&a, &b)| status_name(self.inner.update(a, b))).collect())
    }

    /// [A, B, C, D, E] (rad) or None before sufficient excitation.
    #[getter]
    fn coefficients<'py>(&self, py: Python<'py>) -> Option<Bound<'py, PyArray1<f64>>> {
        self.inner.coefficients().map(|c| PyArray1::from_slice(py, &c))
    }

    /// Status name of the last accepted update.
    #[getter]
    fn status(&self) -> &'static str {
        status_name(self.inner.status())
    }

    /// {sectors, largest_gap_deg, cond} after the last accepted update.
    #[getter]
    fn excitation<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        excitation_dict(py, &self.inner.excitation())
    }

    /// 1-sigma bound of the heading correction over all headings (rad), None before publication.
    #[getter]
    fn correction_sigma(&self) -> Option<f64> {
        self.inner.correction_sigma()
    }

    /// Accepted updates.
    #[getter]
    fn updates(&self) -> u64 {
        self.inner.updates()
    }

    /// Forgotten sample count sum(lam^(n-i)).
    #[getter]
    fn effective_samples(&self) -> f64 {
        self.inner.effective_samples()
    }

    /// Weighted RMS residual (rad), None before data.
    #[getter]
    fn rms_residual(&self) -> Option<f64> {
        self.inner.rms_residual()
    }

    /// Configuration as a dict (lam, ridge, converged_sigma, limits).
    #[getter]
    fn config<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let c = self.inner.config();
        let d = PyDict::new(py);
        d.set_item("lam", c.lambda)?;
        d.set_item("ridge", c.ridge)?;
        d.set_item("converged_sigma", c.converged_sigma)?;
        d.set_item("limits", limits_dict(py, &c.limits)?)?;
        Ok(d)
    }

    /// Calibrated heading (rad, [0, 2 pi)) with the published coefficients, None before.
    fn apply(&self, psi_hat: f64) -> Option<f64> {
        self.inner.apply(psi_hat)
    }
}

fn norm_stats_dict<'py>(py: Python<'py>, s: &NormStats) -> PyResult<Bound<'py, PyDict>> {
    let d = PyDict::new(py);
    d.set_item("rms_pct", s.rms_pct)?;
    d.set_item("std_pct", s.std_pct)?;
    d.set_item("max_pct", s.max_pct)?;
    Ok(d)
}

fn mat3<'py>(py: Python<'py>, m: &Matrix3<f64>) -> Bound<'py, numpy::PyArray2<f64>> {
    Array2::from_shape_fn((3, 3), |(i, j)| m[(i, j)]).into_pyarray(py)
}

/// The items every field calibration has: offset, soft_iron, correction, field_strength, before,
/// after, n_samples, n_inliers.
fn field_dict<'py>(py: Python<'py>, f: &FieldCalibration) -> PyResult<Bound<'py, PyDict>> {
    let d = PyDict::new(py);
    d.set_item("offset", PyArray1::from_slice(py, f.offset.as_slice()))?;
    d.set_item("soft_iron", mat3(py, &f.soft_iron))?;
    d.set_item("correction", mat3(py, &f.correction))?;
    d.set_item("field_strength", f.field_strength)?;
    d.set_item("before", norm_stats_dict(py, &f.before)?)?;
    d.set_item("after", norm_stats_dict(py, &f.after)?)?;
    d.set_item("n_samples", f.n_samples)?;
    d.set_item("n_inliers", f.n_inliers)?;
    Ok(d)
}

fn ellipsoid_dict<'py>(py: Python<'py>, f: &EllipsoidFit) -> PyResult<Bound<'py, PyDict>> {
    let d = field_dict(py, &f.field)?;
    d.set_item("model", f.model.name())?;
    d.set_item("spread_ratio", f.spread_ratio)?;
    d.set_item("coverage", f.coverage)?;
    d.set_item("cond", f.cond)?;
    d.set_item("robust_iterations", f.robust_iterations)?;
    Ok(d)
}

/// Ellipsoid (hard- and soft-iron) calibration of raw field samples m (n, 3) uT, sensor frame:
/// h = correction @ (m - offset), |h| = field_strength.
///
/// model: "sym" (full symmetric, >= 9 samples), "diag" (>= 6), "eye" (sphere, >= 4) or "auto"
/// (choice by sample count and spread, falling back to simpler models). robust: MAD trimming of the
/// norm residual; refine: Levenberg-Marquardt after the algebraic fit; expected_strength (uT):
/// scale the correction to this field norm (else det(correction) = 1). Other keywords override
/// the core's defaults (k_mad 3.5, min_sigma 0.002, max_robust_iter 8, min_spread 0.02,
/// min_coverage 0.1, max_rms_pct 10, max_cond 1e4, max_axis_ratio 3).
/// Returns a dict: model, offset (3,), soft_iron (3, 3), correction (3, 3), field_strength,
/// before / after {rms_pct, std_pct, max_pct} of the field norm against field_strength over the
/// inliers, n_samples, n_inliers, spread_ratio, coverage (smallest principal std of the calibrated
/// field over the strength; 0.577 full sphere), cond (of the algebraic design), robust_iterations.
/// Raises ValueError for degenerate (planar), poorly covering, too few, non-finite or
/// non-ellipsoidal data.
#[pyfunction]
#[pyo3(signature = (m, model="sym", robust=true, *, refine=true, expected_strength=None, k_mad=None, min_sigma=None, max_robust_iter=None, min_spread=None, min_coverage=None, max_rms_pct=None, max_cond=None, max_axis_ratio=None))]
#[allow(clippy::too_many_arguments)]
fn ellipsoid_fit<'py>(
    py: Python<'py>,
    m: PyReadonlyArray2<'py, f64>,
    model: &str,
    robust: bool,
    refine: bool,
    expected_strength: Option<f64>,
    k_mad: Option<f64>,
    min_sigma: Option<f64>,
    max_robust_iter: Option<usize>,
    min_spread: Option<f64>,
    min_coverage: Option<f64>,
    max_rms_pct: Option<f64>,
    max_cond: Option<f64>,
    max_axis_ratio: Option<f64>,
) -> PyResult<Bound<'py, PyDict>> {
    let samples = rows3("m", &m)?;
    let d = EllipsoidOptions::default();
    let opts = EllipsoidOptions {
        robust,
        refine,
        expected_strength,
        k_mad: k_mad.unwrap_or(d.k_mad),
        min_sigma: min_sigma.unwrap_or(d.min_sigma),
        max_robust_iter: max_robust_iter.unwrap_or(d.max_robust_iter),
        min_spread: min_spread.unwrap_or(d.min_spread),
        min_coverage: min_coverage.unwrap_or(d.min_coverage),
        max_rms_pct: max_rms_pct.unwrap_or(d.max_rms_pct),
        max_cond: max_cond.unwrap_or(d.max_cond),
        max_axis_ratio: max_axis_ratio.unwrap_or(d.max_axis_ratio),
    };
    let chosen = match model {
        "auto" => None,
        name => Some(name.parse::<EllipsoidModel>().map_err(|e| cal_err("ellipsoid_fit", e))?),
    };
    let fit = py
        .allow_threads(|| match chosen {
            None => fit_ellipsoid_auto(&samples, &opts),
            Some(mdl) => fit_ellipsoid(&samples, mdl, &opts),
        })
        .map_err(|e| cal_err("ellipsoid calibration refused", e))?;
    ellipsoid_dict(py, &fit)
}

/// The model "auto" would try first for these samples ("sym", "diag" or "eye").
#[pyfunction]
fn ellipsoid_choose_model(m: PyReadonlyArray2<'_, f64>) -> PyResult<&'static str> {
    Ok(choose_model(&rows3("m", &m)?).name())
}

/// Spread ratio sqrt(lambda_min / lambda_max) of the sample covariance (1 full sphere, 0 plane).
#[pyfunction]
fn ellipsoid_spread_ratio(m: PyReadonlyArray2<'_, f64>) -> PyResult<f64> {
    Ok(spread_ratio(&rows3("m", &m)?))
}

fn robust_from(
    d: RobustOptions,
    k_mad: Option<f64>,
    max_iter: Option<usize>,
    max_outlier_fraction: Option<f64>,
) -> RobustOptions {
    RobustOptions {
        k_mad: k_mad.unwrap_or(d.k_mad),
        min_sigma: d.min_sigma,
        max_iter: max_iter.unwrap_or(d.max_iter),
        max_outlier_fraction: max_outlier_fraction.unwrap_or(d.max_outlier_fraction),
        min_inliers: d.min_inliers,
    }
}

/// Attitude-aided vector calibration m = S expected + b of raw field samples m (n, 3) uT against
/// the field a known attitude predicts in the sensor frame, expected (n, 3) uT, by robust linear
/// least squares (two starts, MAD rejection).
///
/// model: "general" (any S, needs some tilt) or "level" (S symmetric with S_zz = 1, b_z the
/// effective vertical offset: a vehicle that hardly tilts). Other keywords override the core's
/// defaults (k_mad 5, max_iter 10, max_outlier_fraction 0.4, min_spread 0.2,
/// min_vertical_spread_uT 0.1, max_sigma_offset_uT 0.5, max_axis_ratio 3).
/// Returns a dict: model, offset (3,), soft_iron (3, 3), correction (3, 3), field_strength (median
/// expected norm), before / after {rms_pct, std_pct, max_pct}, n_samples, n_inliers, spread (3,)
/// principal std of the expected field (uT, largest first), cond, sigma_offset, sigma_soft_iron,
/// residual_rms (uT). Raises ValueError explaining a refusal.
#[pyfunction]
#[pyo3(signature = (m, expected, *, model="general", k_mad=None, max_iter=None, max_outlier_fraction=None, min_spread=None, min_vertical_spread_uT=None, max_sigma_offset_uT=None, max_axis_ratio=None))]
#[allow(clippy::too_many_arguments, non_snake_case)]
fn vector_fit<'py>(
    py: Python<'py>,
    m: PyReadonlyArray2<'py, f64>,
    expected: PyReadonlyArray2<'py, f64>,
    model: &str,
    k_mad: Option<f64>,
    max_iter: Option<usize>,
    max_outlier_fraction: Option<f64>,
    min_spread: Option<f64>,
    min_vertical_spread_uT: Option<f64>,
    max_sigma_offset_uT: Option<f64>,
    max_axis_ratio: Option<f64>,
) -> PyResult<Bound<'py, PyDict>> {
    let (raw, exp) = (rows3("m", &m)?, rows3("expected", &expected)?);
    let model: VectorModel = model
        .parse()
        .map_err(|_| PyValueError::new_err(format!("vector model must be one of general, level, got {model:?}")))?;
    let d = VectorOptions::default();
    let opts = VectorOptions {
        model,
        robust: robust_from(d.robust, k_mad, max_iter, max_outlier_fraction),
        min_spread: min_spread.unwrap_or(d.min_spread),
        min_vertical_spread: min_vertical_spread_uT.unwrap_or(d.min_vertical_spread),
        max_sigma_offset: max_sigma_offset_uT.unwrap_or(d.max_sigma_offset),
        max_axis_ratio: max_axis_ratio.unwrap_or(d.max_axis_ratio),
    };
    let f = py
        .allow_threads(|| fit_vector(&raw, &exp, &opts))
        .map_err(|e| cal_err("vector calibration refused", e))?;
    let out = field_dict(py, &f.field)?;
    out.set_item("model", f.model.name())?;
    out.set_item("spread", PyArray1::from_slice(py, &f.spread))?;
    out.set_item("cond", f.cond)?;
    out.set_item("sigma_offset", f.sigma_offset)?;
    out.set_item("sigma_soft_iron", f.sigma_soft_iron)?;
    out.set_item("residual_rms", f.residual_rms)?;
    Ok(out)
}

/// Level ellipsoid calibration of a vehicle that hardly tilts: raw field samples m (n, 3) uT
/// against the Earth field, field: N, E, D (3,) or H, D (2,) uT. No attitude is used.
///
/// refine: Gauss-Newton on the field-norm residual after the closed form. Other keywords override
/// the core's defaults (vertical_weight 1, k_mad 5, max_iter 10, max_outlier_fraction 0.4,
/// min_spread 0.2, min_sectors 8, max_gap_deg 90, min_sector_weight 3, max_axis_ratio 3,
/// max_rms_pct 10, max_tilt_deg 10).
/// Returns a dict: offset (3,), soft_iron (3, 3), correction (3, 3), horizontal, down,
/// field_strength (uT), before / after {rms_pct, std_pct, max_pct}, n_samples, n_inliers, sectors,
/// max_gap_deg, spread_major, spread_minor (of m_xy over H), tilt_p90_deg, refinement ("closed
/// form" or "gauss-newton"), residual_rms (uT). Raises ValueError explaining a refusal.
#[pyfunction]
#[pyo3(signature = (m, field, *, refine=true, vertical_weight=None, k_mad=None, max_iter=None, max_outlier_fraction=None, min_spread=None, min_sectors=None, max_gap_deg=None, min_sector_weight=None, max_axis_ratio=None, max_rms_pct=None, max_tilt_deg=None))]
#[allow(clippy::too_many_arguments)]
fn ellipsoid_level_fit<'py>(
    py: Python<'py>,
    m: PyReadonlyArray2<'py, f64>,
    field: PyReadonlyArray1<'py, f64>,
    refine: bool,
    vertical_weight: Option<f64>,
    k_mad: Option<f64>,
    max_iter: Option<usize>,
    max_outlier_fraction: Option<f64>,
    min_spread: Option<f64>,
    min_sectors: Option<usize>,
    max_gap_deg: Option<f64>,
    min_sector_weight: Option<f64>,
    max_axis_ratio: Option<f64>,
    max_rms_pct: Option<f64>,
    max_tilt_deg: Option<f64>,
) -> PyResult<Bound<'py, PyDict>> {
    let raw = rows3("m", &m)?;
    let (h, dn) = match vec1(&field).as_slice() {
        [n, e, d] => (n.hypot(*e), *d),
        [h, d] => (*h, *d),
        other => {
            return Err(PyValueError::new_err(format!(
                "the field must be N,E,D or H,D in uT, got {} values",
                other.len()
            )))
        }
    };
    let d = LevelOptions::default();
    let opts = LevelOptions {
        refine,
        vertical_weight: vertical_weight.unwrap_or(d.vertical_weight),
        robust: robust_from(d.robust, k_mad, max_iter, max_outlier_fraction),
        min_spread: min_spread.unwrap_or(d.min_spread),
        min_sectors: min_sectors.unwrap_or(d.min_sectors),
        max_gap_deg: max_gap_deg.unwrap_or(d.max_gap_deg),
        min_sector_weight: min_sector_weight.unwrap_or(d.min_sector_weight),
        max_axis_ratio: max_axis_ratio.unwrap_or(d.max_axis_ratio),
        max_rms_pct: max_rms_pct.unwrap_or(d.max_rms_pct),
        max_tilt_deg: max_tilt_deg.unwrap_or(d.max_tilt_deg),
    };
    let f = py
        .allow_threads(|| fit_ellipsoid_level(&raw, h, dn, &opts))
        .map_err(|e| match e {
            CalError::InvalidParameter(what) => PyValueError::new_err(format!("{what}, got H {h}, D {dn}")),
            e => cal_err("level ellipsoid calibration refused", e),
        })?;
    let out = field_dict(py, &f.field)?;
    out.set_item("horizontal", f.horizontal)?;
    out.set_item("down", f.down)?;
    out.set_item("sectors", f.sectors)?;
    out.set_item("max_gap_deg", f.max_gap_deg)?;
    out.set_item("spread_major", f.spread_major)?;
    out.set_item("spread_minor", f.spread_minor)?;
    out.set_item("tilt_p90_deg", f.tilt_p90_deg)?;
    out.set_item("refinement", if f.refined { "gauss-newton" } else { "closed form" })?;
    out.set_item("residual_rms", f.residual_rms)?;
    Ok(out)
}

/// Registers the calibration functions and classes in the extension module.
pub fn register(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add("CoverageError", m.py().get_type::<CoverageError>())?;
    m.add_function(wrap_pyfunction!(harmonic_fit, m)?)?;
    m.add_function(wrap_pyfunction!(py_heading_coverage, m)?)?;
    m.add_function(wrap_pyfunction!(py_harmonic_correction, m)?)?;
    m.add_function(wrap_pyfunction!(py_harmonic_apply, m)?)?;
    m.add_class::<PyHarmonicRls>()?;
    m.add_function(wrap_pyfunction!(ellipsoid_fit, m)?)?;
    m.add_function(wrap_pyfunction!(ellipsoid_choose_model, m)?)?;
    m.add_function(wrap_pyfunction!(ellipsoid_spread_ratio, m)?)?;
    m.add_function(wrap_pyfunction!(vector_fit, m)?)?;
    m.add_function(wrap_pyfunction!(ellipsoid_level_fit, m)?)?;
    Ok(())
}
