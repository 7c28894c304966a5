//! Magnetometer calibration (docs/theory.md).
//!
//! Two independent methods:
//!
//! * **Harmonic ("swinging") calibration**, the paper's method (8)-(15): a five-term Fourier model of
//!   the heading error `dpsi = wrap(psi_ref − psi_hat)` as a function of the tilt-compensated magnetic
//!   heading `psi_hat`, fitted by least squares against a reference heading (GPS course, a reference
//!   INS, known headings). Batch form [`fit_harmonic`] and recursive form [`HarmonicRls`]. Both refuse
//!   to return coefficients unless the data determine them (heading coverage and the condition
//!   number of the column-normalised regression matrix, see [`ExcitationLimits`]).
//! * **Ellipsoid calibration** (attitude independent), [`fit_ellipsoid`]: raw field samples
//!   `m = S h + b` (uT, body frame), hard-iron offset `b`, symmetric positive-definite soft-iron
//!   matrix `S`, calibrated field `h = W (m − b)` with `W = S^-1` on a sphere of radius `B` (the field
//!   strength). Models [`EllipsoidModel::Eye`], [`EllipsoidModel::Diag`], [`EllipsoidModel::Sym`]
//!   as MATLAB's `magcal`.
//!
//! Angles in rad, field in uT. Every failure is an explicit [`CalError`]; no function returns
//! non-finite or unconstrained numbers. Needs `alloc` only for the ellipsoid fit's per-sample
//! residuals (medians for the outlier test).

// `!(x > limit)` is deliberate throughout: it is also true for NaN, so non-finite numbers are
// refused rather than passed.
#![allow(clippy::neg_cmp_op_on_partial_ord)]

use crate::math::real::Real;
use crate::math::real::consts::PI;
use core::fmt;

const TWO_PI: Real = 2.0 * PI;

use crate::math::rotation::{wrap_2pi, wrap_pi};

// ---------------------------------------------------------------------------------------------
// Errors
// ---------------------------------------------------------------------------------------------

/// Why a calibration was refused.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum CalError {
    /// Fewer samples than the model has free parameters (or than the method needs).
    TooFewSamples { needed: usize, got: usize },
    /// Two inputs that must pair up sample by sample have different lengths.
    LengthMismatch { expected: usize, got: usize },
    /// A NaN or infinity in the input at sample `index`.
    NonFinite { index: usize },
    /// Harmonic fit: the headings do not determine the five coefficients. `sectors` is the number of
    /// occupied 30° sectors of `psi_hat`, `largest_gap_deg` the largest run of empty sectors, `cond`
    /// the condition number of the column-normalised regression matrix (∞ if rank deficient).
    InsufficientExcitation {
        sectors: usize,
        largest_gap_deg: Real,
        cond: Real,
    },
    /// Ellipsoid fit: the samples span (nearly) a plane or a line. `spread_ratio` is
    /// sqrt(λ_min/λ_max) of the sample covariance (1 for a full sphere, 0 for a plane).
    Degenerate { spread_ratio: Real },
    /// Ellipsoid fit: the calibrated samples cover too little of the sphere. `coverage` is the
    /// smallest principal standard deviation of the calibrated field over the field strength
    /// (0.577 for a full sphere, 0.29 for a hemisphere, about 0 for a ring or a stationary sensor).
    PoorCoverage { coverage: Real },
    /// Ellipsoid fit: the calibrated field norm still scatters by `rms_pct` % of the strength (RMS
    /// over the inliers), more than any real calibration leaves: the samples do not lie on an
    /// ellipsoid (a noise blob, a sensor that is not a magnetometer, heavy disturbance).
    PoorFit { rms_pct: Real },
    /// Ellipsoid fit: the column-normalised design matrix is too ill-conditioned.
    IllConditioned { cond: Real },
    /// Ellipsoid fit: the fitted quadric is not an ellipsoid.
    NotPositiveDefinite,
    /// Ellipsoid fit: the soft-iron correction's axis ratio exceeds the plausibility limit.
    ImplausibleSoftIron { axis_ratio: Real },
    /// Vector fit: the expected field does not spread enough in its second (`direction` 2: the
    /// vehicle did not turn) or third principal direction (3: no tilt), `spread` and `needed` in uT.
    ExpectedFieldSpread { direction: usize, spread: Real, needed: Real },
    /// Vector fit: the predicted 1-σ of the offset, `sigma` (uT), exceeds `limit`; `cond` is the
    /// condition number of the column-normalised regression matrix.
    UndeterminedOffset { sigma: Real, limit: Real, cond: Real },
    /// Vector and level fits: the soft-iron matrix `S` has condition number `cond` above the limit
    /// or determinant `det` ≤ 0 (a reflection).
    ImplausibleSoftIronMatrix { cond: Real, det: Real },
    /// Robust fits: `outliers` of `samples` rejected, more than `max_fraction` (or too few left).
    TooManyOutliers { outliers: usize, samples: usize, max_fraction: Real },
    /// Level fit: the horizontal field spreads only `spread` uT in its second direction, `needed`
    /// uT needed (a straight drive, a stuck sensor).
    HorizontalSpread { spread: Real, needed: Real },
    /// Level fit: the horizontal field does not trace an ellipse.
    NotAnEllipse,
    /// Level fit: the calibrated headings occupy `sectors` of the 30° sectors with a largest empty
    /// arc of `largest_gap_deg`, against `min_sectors` and `max_gap_deg`.
    HeadingSectors { sectors: usize, largest_gap_deg: Real, min_sectors: usize, max_gap_deg: Real },
    /// Level fit: the vertical field departs from `D` by `vertical_p90` uT (90th percentile),
    /// about `tilt_deg` of tilt, above `limit_deg`.
    TooMuchTilt { vertical_p90: Real, tilt_deg: Real, limit_deg: Real },
    /// A parameter outside its documented range.
    InvalidParameter(&'static str),
}

impl fmt::Display for CalError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match *self {
            CalError::TooFewSamples { needed, got } => {
                write!(f, "too few samples: {got} given, at least {needed} needed")
            }
            CalError::LengthMismatch { expected, got } => {
                write!(f, "length mismatch: expected {expected} samples, got {got}")
            }
            CalError::NonFinite { index } => write!(f, "non-finite value at sample {index}"),
            CalError::InsufficientExcitation { sectors, largest_gap_deg, cond } => write!(
                f,
                "insufficient heading excitation: {sectors} of {} 30-degree sectors \
                 occupied, largest empty arc {largest_gap_deg:.0} deg, condition number {cond:.3e}",
                harmonic::N_SECTORS
            ),
            CalError::Degenerate { spread_ratio } => write!(
                f,
                "degenerate field samples (nearly planar or collinear): spread ratio {spread_ratio:.3e}"
            ),
            CalError::PoorCoverage { coverage } => write!(
                f,
                "field samples cover too little of the sphere: smallest calibrated spread \
                 {:.1} % of the field strength",
                100.0 * coverage
            ),
            CalError::PoorFit { rms_pct } => write!(
                f,
                "field samples do not lie on an ellipsoid: calibrated norm scatters by \
                 {rms_pct:.1} % RMS"
            ),
            CalError::IllConditioned { cond } => {
                write!(f, "ill-conditioned ellipsoid fit: condition number {cond:.3e}")
            }
            CalError::NotPositiveDefinite => {
                write!(f, "fitted quadric is not an ellipsoid (not positive definite)")
            }
            CalError::ImplausibleSoftIron { axis_ratio } => write!(
                f,
                "implausible soft-iron correction: axis ratio {axis_ratio:.3} exceeds the limit"
            ),
            CalError::ExpectedFieldSpread { direction: 2, spread, needed } => write!(
                f,
                "insufficient excitation: the expected field spreads {spread:.2} uT in its second \
                 direction, {needed:.2} uT needed (turn through more headings)"
            ),
            CalError::ExpectedFieldSpread { spread, needed, .. } => write!(
                f,
                "insufficient excitation: the expected field spreads {spread:.3} uT in its third \
                 direction, {needed} uT needed (the data must include some tilt; for a vehicle that \
                 hardly tilts use model 'level')"
            ),
            CalError::UndeterminedOffset { sigma, limit, cond } => write!(
                f,
                "the offset is undetermined (predicted 1-sigma {sigma:.2} uT > {limit} uT; condition \
                 number {cond:.3e})"
            ),
            CalError::ImplausibleSoftIronMatrix { cond, det } => write!(
                f,
                "implausible soft-iron matrix (condition number {cond:.3}, determinant {det:.3})"
            ),
            CalError::TooManyOutliers { outliers, samples, max_fraction } => write!(
                f,
                "{outliers} of {samples} samples are outliers (more than {:.0} %)",
                100.0 * max_fraction
            ),
            CalError::HorizontalSpread { spread, needed } => write!(
                f,
                "insufficient heading coverage: the horizontal field spreads {spread:.2} uT in its \
                 second direction, {needed:.2} uT needed (turn through more headings)"
            ),
            CalError::NotAnEllipse => write!(
                f,
                "insufficient heading coverage: the horizontal field does not trace an ellipse \
                 (turn through more headings)"
            ),
            CalError::HeadingSectors { sectors, largest_gap_deg, min_sectors, max_gap_deg } => write!(
                f,
                "insufficient heading coverage: {sectors} of {} sectors, largest empty arc \
                 {largest_gap_deg:.0} deg (at least {min_sectors} sectors and at most {max_gap_deg:.0} \
                 deg needed)",
                harmonic::N_SECTORS
            ),
            CalError::TooMuchTilt { vertical_p90, tilt_deg, limit_deg } => write!(
                f,
                "the vehicle tilts too much for the level model: the vertical field departs from D \
                 by up to {vertical_p90:.2} uT (90th percentile), about {tilt_deg:.1} deg of tilt \
                 (limit {limit_deg} deg; use the 3-D ellipsoid or the vector calibration)"
            ),
            CalError::InvalidParameter(what) => write!(f, "invalid parameter: {what}"),
        }
    }
}

#[cfg(feature = "std")]
impl std::error::Error for CalError {}

mod lsq;
pub mod harmonic;
pub mod online;
pub mod hard_iron;
#[cfg(feature = "alloc")]
pub mod ellipsoid;
#[cfg(feature = "alloc")]
pub mod level;
#[cfg(feature = "alloc")]
pub mod robust;
#[cfg(feature = "alloc")]
pub mod vector;
#[cfg(all(test, feature = "alloc"))]
mod tests;
