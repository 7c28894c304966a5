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

use core::f64::consts::PI;
use core::fmt;

const TWO_PI: f64 = 2.0 * PI;

/// Wrap an angle (rad) to (−π, π].
pub fn wrap_pi(a: f64) -> f64 {
    let x = wrap_2pi(a);
    if x > PI {
        x - TWO_PI
    } else {
        x
    }
}

/// Wrap an angle (rad) to [0, 2π).
pub fn wrap_2pi(a: f64) -> f64 {
    let x = a - TWO_PI * libm::floor(a / TWO_PI);
    // Rounding can give exactly 2π for tiny negative inputs.
    if x >= TWO_PI {
        0.0
    } else {
        x
    }
}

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
        largest_gap_deg: f64,
        cond: f64,
    },
    /// Ellipsoid fit: the samples span (nearly) a plane or a line. `spread_ratio` is
    /// sqrt(λ_min/λ_max) of the sample covariance (1 for a full sphere, 0 for a plane).
    Degenerate { spread_ratio: f64 },
    /// Ellipsoid fit: the calibrated samples cover too little of the sphere. `coverage` is the
    /// smallest principal standard deviation of the calibrated field over the field strength
    /// (0.577 for a full sphere, 0.29 for a hemisphere, about 0 for a ring or a stationary sensor).
    PoorCoverage { coverage: f64 },
    /// Ellipsoid fit: the calibrated field norm still scatters by `rms_pct` % of the strength (RMS
    /// over the inliers), more than any real calibration leaves: the samples do not lie on an
    /// ellipsoid (a noise blob, a sensor that is not a magnetometer, heavy disturbance).
    PoorFit { rms_pct: f64 },
    /// Ellipsoid fit: the column-normalised design matrix is too ill-conditioned.
    IllConditioned { cond: f64 },
    /// Ellipsoid fit: the fitted quadric is not an ellipsoid.
    NotPositiveDefinite,
    /// Ellipsoid fit: the soft-iron correction's axis ratio exceeds the plausibility limit.
    ImplausibleSoftIron { axis_ratio: f64 },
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
            CalError::InvalidParameter(what) => write!(f, "invalid parameter: {what}"),
        }
    }
}

#[cfg(feature = "std")]
impl std::error::Error for CalError {}

mod lsq;
pub mod harmonic;
pub mod online;
#[cfg(feature = "alloc")]
pub mod ellipsoid;
#[cfg(all(test, feature = "alloc"))]
mod tests;
