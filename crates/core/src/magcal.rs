//! Magnetometer calibration (SYSTEM.md section 5).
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

extern crate alloc;

use alloc::vec::Vec;
use core::f64::consts::PI;
use core::fmt;
use nalgebra::{Cholesky, Matrix3, SMatrix, SVector, SymmetricEigen, Vector3};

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
                "insufficient heading excitation: {sectors} of {N_SECTORS} 30-degree sectors \
                 occupied, largest empty arc {largest_gap_deg:.0} deg, condition number {cond:.3e}"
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

// ---------------------------------------------------------------------------------------------
// Small linear-algebra helpers (fixed size, no allocation, any P)
// ---------------------------------------------------------------------------------------------

/// Square-root information form of a (exponentially weighted) linear least-squares problem
/// `min Σ w_i (y_i − h_iᵀ x)²`: upper-triangular `R` and `z` with `RᵀR = Σ w h hᵀ`, `Rᵀz = Σ w h y`,
/// updated row by row with Givens rotations. This is QR least squares without storing the rows, so
/// the condition number is that of the regression matrix itself, not its square.
#[derive(Clone, Debug)]
struct SqrtInfo<const P: usize> {
    r: SMatrix<f64, P, P>,
    z: SVector<f64, P>,
    /// Weighted residual sum of squares at the least-squares solution.
    rss: f64,
    /// Sum of weights (the effective sample count).
    weight: f64,
}

impl<const P: usize> SqrtInfo<P> {
    fn new() -> Self {
        Self {
            r: SMatrix::zeros(),
            z: SVector::zeros(),
            rss: 0.0,
            weight: 0.0,
        }
    }

    /// Multiply all past information by `lambda` (exponential forgetting).
    fn forget(&mut self, lambda: f64) {
        let s = libm::sqrt(lambda);
        self.r *= s;
        self.z *= s;
        self.rss *= lambda;
        self.weight *= lambda;
    }

    /// Add one row `h`, observation `y`, unit weight.
    fn add(&mut self, h: &SVector<f64, P>, y: f64) {
        let mut x = *h;
        let mut yy = y;
        for j in 0..P {
            if x[j] == 0.0 {
                continue;
            }
            let rjj = self.r[(j, j)];
            let rho = libm::hypot(rjj, x[j]);
            let (c, s) = (rjj / rho, x[j] / rho);
            self.r[(j, j)] = rho;
            for k in j + 1..P {
                let (a, b) = (self.r[(j, k)], x[k]);
                self.r[(j, k)] = c * a + s * b;
                x[k] = -s * a + c * b;
            }
            let (a, b) = (self.z[j], yy);
            self.z[j] = c * a + s * b;
            yy = -s * a + c * b;
        }
        self.rss += yy * yy;
        self.weight += 1.0;
    }

    /// Least-squares solution of `min |R x − z|² + ridge |x|²`, or `None` if singular.
    fn solve(&self, ridge: f64) -> Option<SVector<f64, P>> {
        let mut a = self.clone();
        if ridge > 0.0 {
            let s = libm::sqrt(ridge);
            for j in 0..P {
                let mut e = SVector::<f64, P>::zeros();
                e[j] = s;
                a.add(&e, 0.0);
            }
        }
        let dmax = (0..P).map(|j| a.r[(j, j)].abs()).fold(0.0, f64::max);
        let mut x = SVector::<f64, P>::zeros();
        for i in (0..P).rev() {
            let d = a.r[(i, i)];
            if !(d.abs() > 1e-13 * dmax) {
                return None;
            }
            let mut acc = a.z[i];
            for k in i + 1..P {
                acc -= a.r[(i, k)] * x[k];
            }
            x[i] = acc / d;
        }
        x.iter().all(|v| v.is_finite()).then_some(x)
    }

    /// Condition number of the regression matrix with its columns scaled to unit norm (∞ if a
    /// column is zero or the columns are dependent). Column scaling removes the arbitrary units of
    /// the regressors, so the figure measures only how well the data separate them.
    fn cond_normalised(&self) -> f64 {
        let norms: SVector<f64, P> = SVector::from_fn(|j, _| self.r.column(j).norm());
        let nmax = norms.max();
        if !(nmax > 0.0) || norms.iter().any(|&c| !(c > 1e-12 * nmax)) {
            return f64::INFINITY;
        }
        let a = SMatrix::<f64, P, P>::from_fn(|i, j| self.r[(i, j)] / norms[j]);
        cond_of(&a)
    }

    /// Smallest singular value of `R` (of the weighted regression matrix).
    fn sigma_min(&self) -> f64 {
        singular_values(self.r).min()
    }
}

/// Singular values by one-sided (Hestenes) Jacobi rotations: accurate for small dense matrices and
/// free of the dimension trait bounds nalgebra's SVD needs in generic code.
fn singular_values<const P: usize>(mut a: SMatrix<f64, P, P>) -> SVector<f64, P> {
    for _sweep in 0..60 {
        let mut off = 0.0_f64;
        for p in 0..P {
            for q in p + 1..P {
                let (mut alpha, mut beta, mut gamma) = (0.0, 0.0, 0.0);
                for i in 0..P {
                    alpha += a[(i, p)] * a[(i, p)];
                    beta += a[(i, q)] * a[(i, q)];
                    gamma += a[(i, p)] * a[(i, q)];
                }
                let scale = libm::sqrt(alpha * beta);
                if !(scale > 0.0) || gamma.abs() <= 1e-15 * scale {
                    continue;
                }
                off = off.max(gamma.abs() / scale);
                let zeta = (beta - alpha) / (2.0 * gamma);
                let t = zeta.signum() / (zeta.abs() + libm::sqrt(1.0 + zeta * zeta));
                let c = 1.0 / libm::sqrt(1.0 + t * t);
                let s = c * t;
                for i in 0..P {
                    let (x, y) = (a[(i, p)], a[(i, q)]);
                    a[(i, p)] = c * x - s * y;
                    a[(i, q)] = s * x + c * y;
                }
            }
        }
        if off <= 1e-15 {
            break;
        }
    }
    SVector::from_fn(|j, _| a.column(j).norm())
}

fn cond_of<const P: usize>(a: &SMatrix<f64, P, P>) -> f64 {
    let s = singular_values(*a);
    let (smax, smin) = (s.max(), s.min());
    if smin > 0.0 {
        smax / smin
    } else {
        f64::INFINITY
    }
}

// ---------------------------------------------------------------------------------------------
// Harmonic (swinging) calibration
// ---------------------------------------------------------------------------------------------

/// Number of heading sectors of the coverage test.
pub const N_SECTORS: usize = 12;
/// Width of one heading sector (deg).
pub const SECTOR_WIDTH_DEG: f64 = 360.0 / N_SECTORS as f64;

/// Thresholds of the excitation test that must pass before the five harmonic coefficients are
/// fitted or published.
///
/// Why these defaults: five equally spaced headings already make the regression perfectly
/// conditioned, so the condition number alone cannot reject sparse data; the coverage test requires
/// headings spread around the circle, and the condition number then catches a lopsided
/// distribution inside it. With headings spread uniformly over a contiguous span the normalised
/// condition number is 1.0 (360°), 2.9 (270°), 5.2 (240°), 9.8 (210°), 21 (180°), 144 (120°): the
/// fit extrapolates into the gap, and the defaults (≥ 8 of 12 sectors, no empty arc wider than 90°,
/// condition number ≤ 10) accept about 270° of coverage or more.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ExcitationLimits {
    /// Minimum number of occupied 30° sectors of `psi_hat` (default 8 of 12).
    pub min_sectors: usize,
    /// Maximum largest run of empty sectors (deg, default 90).
    pub max_gap_deg: f64,
    /// Maximum condition number of the column-normalised regression matrix (default 10).
    pub max_cond: f64,
    /// A sector counts as occupied when it holds at least this (forgotten) weight of samples
    /// (default 3, so a single stray heading does not count).
    pub min_sector_weight: f64,
}

impl Default for ExcitationLimits {
    fn default() -> Self {
        Self {
            min_sectors: 8,
            max_gap_deg: 90.0,
            max_cond: 10.0,
            min_sector_weight: 3.0,
        }
    }
}

/// Measured excitation of a harmonic data set.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Excitation {
    /// Occupied 30° sectors of `psi_hat`.
    pub sectors: usize,
    /// Largest run of empty sectors (deg; 360 when no sector is occupied).
    pub largest_gap_deg: f64,
    /// Condition number of the column-normalised regression matrix (∞ if rank deficient).
    pub cond: f64,
}

impl Excitation {
    fn from_parts(weights: &[f64; N_SECTORS], min_weight: f64, cond: f64) -> Self {
        let occupied = |k: usize| weights[k % N_SECTORS] >= min_weight;
        let sectors = (0..N_SECTORS).filter(|&k| occupied(k)).count();
        let gap = if sectors == 0 {
            N_SECTORS
        } else {
            // Longest circular run of empty sectors: scan twice round the circle.
            let (mut best, mut run) = (0, 0);
            for k in 0..2 * N_SECTORS {
                run = if occupied(k) { 0 } else { run + 1 };
                best = best.max(run);
            }
            best.min(N_SECTORS)
        };
        Self {
            sectors,
            largest_gap_deg: gap as f64 * SECTOR_WIDTH_DEG,
            cond,
        }
    }

    /// Whether the excitation satisfies `limits`.
    pub fn passes(&self, limits: &ExcitationLimits) -> bool {
        self.sectors >= limits.min_sectors
            && self.largest_gap_deg <= limits.max_gap_deg
            && self.cond <= limits.max_cond
    }

    fn error(&self) -> CalError {
        CalError::InsufficientExcitation {
            sectors: self.sectors,
            largest_gap_deg: self.largest_gap_deg,
            cond: self.cond,
        }
    }
}

fn sector_of(psi: f64) -> usize {
    let k = (wrap_2pi(psi) / (TWO_PI / N_SECTORS as f64)) as usize;
    k.min(N_SECTORS - 1)
}

/// Heading coverage of the headings `psi` (rad): the occupied 30° sectors (a sector counts with
/// at least `min_sector_weight` samples) and the largest circular run of empty ones (deg), the
/// sector rule of the harmonic fit's excitation test, for other fits that need headings round the
/// circle.
pub fn heading_coverage(psi: &[f64], min_sector_weight: f64) -> (usize, f64) {
    let mut weights = [0.0; N_SECTORS];
    for &p in psi {
        weights[sector_of(p)] += 1.0;
    }
    let e = Excitation::from_parts(&weights, min_sector_weight, 0.0);
    (e.sectors, e.largest_gap_deg)
}

/// Regression row (10): `[1, sin ψ̂, cos ψ̂, sin 2ψ̂, cos 2ψ̂]`.
pub fn harmonic_regressor(psi_hat: f64) -> [f64; 5] {
    let (s, c) = (libm::sin(psi_hat), libm::cos(psi_hat));
    [1.0, s, c, 2.0 * s * c, c * c - s * s]
}

/// Heading correction (8) `A + B sin ψ̂ + C cos ψ̂ + D sin 2ψ̂ + E cos 2ψ̂` (rad) for coefficients
/// `[A, B, C, D, E]` (rad).
pub fn harmonic_correction(coefficients: &[f64; 5], psi_hat: f64) -> f64 {
    let h = harmonic_regressor(psi_hat);
    h.iter().zip(coefficients).map(|(a, b)| a * b).sum()
}

/// Calibrated heading (15), wrapped to [0, 2π).
pub fn harmonic_apply(coefficients: &[f64; 5], psi_hat: f64) -> f64 {
    wrap_2pi(psi_hat + harmonic_correction(coefficients, psi_hat))
}

/// Result of [`fit_harmonic`].
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct HarmonicFit {
    /// `[A, B, C, D, E]` of (8), rad.
    pub coefficients: [f64; 5],
    /// RMS of the heading error after calibration on the fitted data (rad).
    pub rms_residual: f64,
    /// RMS of the uncalibrated heading error `wrap(psi_ref − psi_hat)` (rad).
    pub rms_before: f64,
    /// Number of samples fitted.
    pub n: usize,
    /// Excitation of the fitted data.
    pub excitation: Excitation,
}

impl HarmonicFit {
    /// Heading correction (8) at `psi_hat` (rad).
    pub fn correction(&self, psi_hat: f64) -> f64 {
        harmonic_correction(&self.coefficients, psi_hat)
    }

    /// Calibrated heading (15) in [0, 2π) (rad).
    pub fn apply(&self, psi_hat: f64) -> f64 {
        harmonic_apply(&self.coefficients, psi_hat)
    }
}

/// Batch least-squares harmonic calibration (11): `psi_hat` the tilt-compensated magnetic heading,
/// `psi_ref` the reference heading (rad), paired sample by sample. The excitation test runs before
/// the fit; the least-squares problem is solved by QR (Givens), not by the normal equations.
pub fn fit_harmonic(
    psi_hat: &[f64],
    psi_ref: &[f64],
    limits: &ExcitationLimits,
) -> Result<HarmonicFit, CalError> {
    if psi_ref.len() != psi_hat.len() {
        return Err(CalError::LengthMismatch {
            expected: psi_hat.len(),
            got: psi_ref.len(),
        });
    }
    let n = psi_hat.len();
    if n < 5 {
        return Err(CalError::TooFewSamples { needed: 5, got: n });
    }
    if let Some(index) = (0..n).find(|&i| !(psi_hat[i].is_finite() && psi_ref[i].is_finite())) {
        return Err(CalError::NonFinite { index });
    }
    let mut info = SqrtInfo::<5>::new();
    let mut weights = [0.0; N_SECTORS];
    let mut sum_sq = 0.0;
    for (&ph, &pr) in psi_hat.iter().zip(psi_ref) {
        let dpsi = wrap_pi(pr - ph);
        info.add(&SVector::from(harmonic_regressor(ph)), dpsi);
        weights[sector_of(ph)] += 1.0;
        sum_sq += dpsi * dpsi;
    }
    let excitation =
        Excitation::from_parts(&weights, limits.min_sector_weight, info.cond_normalised());
    if !excitation.passes(limits) {
        return Err(excitation.error());
    }
    let x = info.solve(0.0).ok_or(excitation.error())?;
    Ok(HarmonicFit {
        coefficients: x.into(),
        rms_residual: libm::sqrt(info.rss.max(0.0) / n as f64),
        rms_before: libm::sqrt(sum_sq / n as f64),
        n,
        excitation,
    })
}

/// Configuration of [`HarmonicRls`].
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RlsConfig {
    /// Forgetting factor per update, in (0, 1]. Default 0.9995: an effective memory of
    /// 1/(1−λ) = 2000 updates (33 min of 1 Hz GPS course). The distortion belongs to the vehicle and
    /// is constant over a drive, so the memory must be much longer than the time needed to drive
    /// through all headings on a road network (several minutes); forgetting only follows slow
    /// changes (loads, ageing) and keeps the information bounded.
    pub lambda: f64,
    /// Tikhonov regularisation (rad⁻² information units) added at every solve and never forgotten:
    /// equivalent to `P0 = I/ridge` without the windup of `P` under forgetting. Each row adds
    /// about 1-3 units, so the default 1e-3 is negligible once the coverage test passes.
    pub ridge: f64,
    /// Excitation test (shared with the batch fit).
    pub limits: ExcitationLimits,
    /// `Converged` when the 1-σ bound of the heading-correction uncertainty, over all headings, is
    /// at most this (rad; default 0.2°).
    pub converged_sigma: f64,
}

impl Default for RlsConfig {
    fn default() -> Self {
        Self {
            lambda: 0.9995,
            ridge: 1e-3,
            limits: ExcitationLimits::default(),
            converged_sigma: 0.2 * PI / 180.0,
        }
    }
}

/// Outcome of one [`HarmonicRls::update`].
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum RlsStatus {
    /// The sample had a NaN or infinity; it was ignored and the state is unchanged.
    NonFinite,
    /// The data seen (with forgetting) fail the excitation test; no coefficients are published
    /// (or the last published ones are held, see [`HarmonicRls::coefficients`]).
    InsufficientExcitation {
        sectors: usize,
        largest_gap_deg: f64,
        cond: f64,
    },
    /// Excitation sufficient, estimate published, uncertainty above `converged_sigma`.
    Updating,
    /// Excitation sufficient and the correction uncertainty within `converged_sigma`.
    Converged,
}

/// Recursive least squares with exponential forgetting over the five harmonic coefficients, in
/// square-root information (QR) form: each update forgets `R`, `z` by `sqrt(λ)` and rotates the new
/// row in. The sector occupancy is forgotten with the same λ, so the coverage test always describes
/// the information the estimate actually holds.
#[derive(Clone, Debug)]
pub struct HarmonicRls {
    cfg: RlsConfig,
    info: SqrtInfo<5>,
    sector_weights: [f64; N_SECTORS],
    published: Option<[f64; 5]>,
    sigma: Option<f64>,
    excitation: Excitation,
    status: RlsStatus,
    updates: u64,
}

impl HarmonicRls {
    /// New estimator; `InvalidParameter` unless `0 < lambda ≤ 1`, `ridge > 0` and the limits are
    /// positive.
    pub fn new(cfg: RlsConfig) -> Result<Self, CalError> {
        if !(cfg.lambda > 0.0 && cfg.lambda <= 1.0) {
            return Err(CalError::InvalidParameter("lambda must be in (0, 1]"));
        }
        if !(cfg.ridge > 0.0 && cfg.ridge.is_finite()) {
            return Err(CalError::InvalidParameter(
                "ridge must be positive and finite",
            ));
        }
        if !(cfg.converged_sigma > 0.0 && cfg.limits.max_cond >= 1.0) {
            return Err(CalError::InvalidParameter(
                "converged_sigma must be positive and max_cond at least 1",
            ));
        }
        let excitation = Excitation::from_parts(&[0.0; N_SECTORS], 1.0, f64::INFINITY);
        Ok(Self {
            cfg,
            info: SqrtInfo::new(),
            sector_weights: [0.0; N_SECTORS],
            published: None,
            sigma: None,
            excitation,
            status: excitation_status(&excitation),
            updates: 0,
        })
    }

    /// Add one pair (rad). Non-finite input is refused with [`RlsStatus::NonFinite`] and leaves the
    /// state unchanged.
    pub fn update(&mut self, psi_hat: f64, psi_ref: f64) -> RlsStatus {
        if !(psi_hat.is_finite() && psi_ref.is_finite()) {
            return RlsStatus::NonFinite;
        }
        let lambda = self.cfg.lambda;
        self.info.forget(lambda);
        self.sector_weights.iter_mut().for_each(|w| *w *= lambda);
        self.info.add(
            &SVector::from(harmonic_regressor(psi_hat)),
            wrap_pi(psi_ref - psi_hat),
        );
        self.sector_weights[sector_of(psi_hat)] += 1.0;
        self.updates += 1;

        self.excitation = Excitation::from_parts(
            &self.sector_weights,
            self.cfg.limits.min_sector_weight,
            self.info.cond_normalised(),
        );
        self.status = match self.excitation.passes(&self.cfg.limits) {
            false => excitation_status(&self.excitation),
            true => match self.info.solve(self.cfg.ridge) {
                // Unreachable after a passing condition test, but never publish a failed solve.
                None => excitation_status(&self.excitation),
                Some(x) => {
                    self.published = Some(x.into());
                    let sigma = self.correction_sigma_now();
                    self.sigma = Some(sigma);
                    if sigma <= self.cfg.converged_sigma {
                        RlsStatus::Converged
                    } else {
                        RlsStatus::Updating
                    }
                }
            },
        };
        self.status
    }

    /// 1-σ bound of the heading-correction uncertainty over all headings (rad):
    /// `σ̂ sqrt(max_ψ h(ψ)ᵀ P h(ψ)) ≤ σ̂ sqrt(|h|² λ_max(P))`, `|h|² = 3`, with `P = (RᵀR)^-1` and
    /// `σ̂² = rss / (n_eff − 5)` the weighted residual variance.
    fn correction_sigma_now(&self) -> f64 {
        let dof = self.info.weight - 5.0;
        let smin = self.info.sigma_min();
        if !(dof > 0.0 && smin > 0.0) {
            return f64::INFINITY;
        }
        let var = self.info.rss.max(0.0) / dof;
        libm::sqrt(3.0 * var) / smin
    }

    /// The coefficients `[A, B, C, D, E]` (rad): `None` until the excitation test has passed once.
    /// When the excitation later lapses (a long straight drive forgets the other headings), the
    /// last coefficients published under sufficient excitation are held, never a poorly
    /// determined update.
    pub fn coefficients(&self) -> Option<[f64; 5]> {
        self.published
    }

    /// Calibrated heading (15) with the published coefficients, `None` before excitation.
    pub fn apply(&self, psi_hat: f64) -> Option<f64> {
        self.published.map(|c| harmonic_apply(&c, psi_hat))
    }

    /// Status of the last accepted update.
    pub fn status(&self) -> RlsStatus {
        self.status
    }

    /// Excitation after the last accepted update.
    pub fn excitation(&self) -> Excitation {
        self.excitation
    }

    /// 1-σ bound of the heading correction (rad) at the last publication.
    pub fn correction_sigma(&self) -> Option<f64> {
        self.sigma
    }

    /// Number of accepted updates.
    pub fn updates(&self) -> u64 {
        self.updates
    }

    /// Effective (forgotten) number of samples `Σ λ^(n−i)`.
    pub fn effective_samples(&self) -> f64 {
        self.info.weight
    }

    /// Weighted RMS residual of the current least-squares solution (rad), `None` before any data.
    pub fn rms_residual(&self) -> Option<f64> {
        (self.info.weight > 0.0).then(|| libm::sqrt(self.info.rss.max(0.0) / self.info.weight))
    }

    /// The configuration in use.
    pub fn config(&self) -> &RlsConfig {
        &self.cfg
    }
}

fn excitation_status(e: &Excitation) -> RlsStatus {
    RlsStatus::InsufficientExcitation {
        sectors: e.sectors,
        largest_gap_deg: e.largest_gap_deg,
        cond: e.cond,
    }
}

// ---------------------------------------------------------------------------------------------
// Ellipsoid calibration
// ---------------------------------------------------------------------------------------------

/// Soft-iron model of the ellipsoid fit (MATLAB `magcal` names).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum EllipsoidModel {
    /// Sphere: hard-iron offset and radius only, soft-iron correction `W = I`; the field strength
    /// is the fitted radius. 4 parameters.
    Eye,
    /// Axis-aligned ellipsoid: diagonal `W`. 6 parameters.
    Diag,
    /// General ellipsoid: full symmetric `W`. 9 parameters.
    Sym,
}

impl EllipsoidModel {
    /// Number of free parameters, also the minimum number of samples.
    pub fn min_samples(self) -> usize {
        match self {
            EllipsoidModel::Eye => 4,
            EllipsoidModel::Diag => 6,
            EllipsoidModel::Sym => 9,
        }
    }

    /// `"eye"`, `"diag"` or `"sym"`.
    pub fn name(self) -> &'static str {
        match self {
            EllipsoidModel::Eye => "eye",
            EllipsoidModel::Diag => "diag",
            EllipsoidModel::Sym => "sym",
        }
    }

    /// The next simpler model, if any.
    fn simpler(self) -> Option<Self> {
        match self {
            EllipsoidModel::Sym => Some(EllipsoidModel::Diag),
            EllipsoidModel::Diag => Some(EllipsoidModel::Eye),
            EllipsoidModel::Eye => None,
        }
    }
}

impl core::str::FromStr for EllipsoidModel {
    type Err = CalError;

    fn from_str(s: &str) -> Result<Self, CalError> {
        match s {
            "eye" => Ok(EllipsoidModel::Eye),
            "diag" => Ok(EllipsoidModel::Diag),
            "sym" => Ok(EllipsoidModel::Sym),
            _ => Err(CalError::InvalidParameter(
                "model must be \"eye\", \"diag\" or \"sym\"",
            )),
        }
    }
}

/// Spread of a field norm about the fitted strength `B`, in percent of `B`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct NormStats {
    /// RMS of `(|h| − B)/B` (%).
    pub rms_pct: f64,
    /// Standard deviation of `|h|/B` (%).
    pub std_pct: f64,
    /// Maximum of `||h| − B|/B` (%).
    pub max_pct: f64,
}

impl NormStats {
    fn of(norms: impl Iterator<Item = f64>, strength: f64) -> Self {
        let (mut n, mut s1, mut s2, mut mx) = (0.0, 0.0, 0.0, 0.0_f64);
        for v in norms {
            let e = (v - strength) / strength;
            n += 1.0;
            s1 += e;
            s2 += e * e;
            mx = mx.max(e.abs());
        }
        let mean = s1 / n;
        Self {
            rms_pct: 100.0 * libm::sqrt(s2 / n),
            std_pct: 100.0 * libm::sqrt((s2 / n - mean * mean).max(0.0)),
            max_pct: 100.0 * mx,
        }
    }
}

/// Options of [`fit_ellipsoid`].
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct EllipsoidOptions {
    /// Reject outliers by the norm residual (default true).
    pub robust: bool,
    /// Outlier threshold: a sample is rejected when its relative norm residual `|W(m−b)|/B − 1`
    /// departs from the median by more than `k_mad · max(1.4826 MAD, min_sigma)` (default 3.5,
    /// i.e. 3.5 σ for Gaussian noise).
    pub k_mad: f64,
    /// Floor of the robust σ (relative, default 0.002 = 0.2 %, about the noise of a good MEMS
    /// magnetometer), so that nearly noise-free data do not reject good samples for rounding.
    pub min_sigma: f64,
    /// Maximum number of reject-and-refit rounds (default 8).
    pub max_robust_iter: usize,
    /// Refine the algebraic fit by Levenberg-Marquardt on the norm residual (default true).
    pub refine: bool,
    /// Known field strength (uT), e.g. from the world magnetic model: scales `W` so that the
    /// calibrated field has this norm, which makes `S` physically meaningful. `None` (default):
    /// `det W = 1` (a volume-preserving correction) and `B` is the ellipsoid's geometric-mean
    /// radius. Ignored by the `Eye` model, whose `W` is `I` by definition.
    pub expected_strength: Option<f64>,
    /// Minimum spread ratio sqrt(λ_min/λ_max) of the raw sample covariance (default 0.02): a cheap
    /// test, before fitting, for samples on a plane or a line (a flat circle of samples with 0.3 %
    /// noise has about 0.005).
    pub min_spread: f64,
    /// Minimum coverage after the fit (default 0.1): the smallest principal standard deviation of
    /// the calibrated samples over the field strength, 0.577 for a full sphere. A scale-free
    /// spread ratio cannot tell a sphere from a noise blob (a stationary sensor) or a small cap of
    /// a huge sphere; this can. Every model needs the samples to explore the third dimension: in
    /// simulation (12000 samples, 0.125 uT noise, a 'sym' distortion, ±A° of pitch and roll while
    /// yawing, field 47.9 uT with 56° dip) the coverage is about 0.01 / 0.03 / 0.05 / 0.08 / 0.13
    /// / 0.18 for A = 2 / 5 / 10 / 15 / 25 / 40°, and the 'sym' fit's offset error 38 / 10 / 15 /
    /// 4.4 / 0.36 / 0.06 uT.
    pub min_coverage: f64,
    /// Maximum RMS of the calibrated field norm about the strength over the inliers (%, default
    /// 10; good calibrations leave 0.3-3 %).
    pub max_rms_pct: f64,
    /// Maximum condition number of the column-normalised algebraic design matrix (default 1e4).
    pub max_cond: f64,
    /// Maximum ratio of the largest to smallest principal axis of `W` (default 3; vehicle soft
    /// iron distorts by tens of percent, not by factors).
    pub max_axis_ratio: f64,
}

impl Default for EllipsoidOptions {
    fn default() -> Self {
        Self {
            robust: true,
            k_mad: 3.5,
            min_sigma: 0.002,
            max_robust_iter: 8,
            refine: true,
            expected_strength: None,
            min_spread: 0.02,
            min_coverage: 0.1,
            max_rms_pct: 10.0,
            max_cond: 1e4,
            max_axis_ratio: 3.0,
        }
    }
}

/// Result of [`fit_ellipsoid`]: `h = W (m − b)`, `|h| ≈ B`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct EllipsoidFit {
    pub model: EllipsoidModel,
    /// Hard-iron offset `b` (uT, sensor frame).
    pub offset: Vector3<f64>,
    /// Soft-iron matrix `S = W^-1`, symmetric positive definite.
    pub soft_iron: Matrix3<f64>,
    /// Correction `W`, symmetric positive definite (no arbitrary rotation).
    pub correction: Matrix3<f64>,
    /// Field strength `B` (uT).
    pub field_strength: f64,
    /// Raw norms `|m|` against `B`, over the inliers.
    pub before: NormStats,
    /// Calibrated norms `|W(m − b)|` against `B`, over the inliers.
    pub after: NormStats,
    /// Samples given.
    pub n_samples: usize,
    /// Samples kept by the outlier test.
    pub n_inliers: usize,
    /// Spread ratio of the samples (see [`EllipsoidOptions::min_spread`]).
    pub spread_ratio: f64,
    /// Coverage of the calibrated samples (see [`EllipsoidOptions::min_coverage`]).
    pub coverage: f64,
    /// Normalised condition number of the algebraic fit's design matrix (see
    /// [`EllipsoidOptions::max_cond`]).
    pub cond: f64,
    /// Reject-and-refit rounds performed.
    pub robust_iterations: usize,
}

impl EllipsoidFit {
    /// Calibrated field `W (m − b)` (uT).
    pub fn apply(&self, m: &Vector3<f64>) -> Vector3<f64> {
        self.correction * (m - self.offset)
    }
}

/// Spread ratio sqrt(λ_min/λ_max) of the covariance of the samples (0 for fewer than 2).
pub fn spread_ratio(samples: &[[f64; 3]]) -> f64 {
    let pts: Vec<Vector3<f64>> = samples.iter().map(|s| Vector3::from(*s)).collect();
    spread_of(&pts, &alloc::vec![true; pts.len()])
}

fn spread_of(pts: &[Vector3<f64>], mask: &[bool]) -> f64 {
    let ev = covariance_eigenvalues(masked(pts, mask));
    let (lmin, lmax) = (ev.min().max(0.0), ev.max());
    if lmax > 0.0 {
        libm::sqrt(lmin / lmax)
    } else {
        0.0
    }
}

/// Smallest eigenvalue of the covariance of the points (≥ 0).
fn min_variance(pts: &[Vector3<f64>]) -> f64 {
    covariance_eigenvalues(pts.iter()).min().max(0.0)
}

/// Eigenvalues of the covariance of the points (zeros for fewer than two).
fn covariance_eigenvalues<'a>(pts: impl Iterator<Item = &'a Vector3<f64>> + Clone) -> Vector3<f64> {
    let (n, sum) = pts
        .clone()
        .fold((0.0, Vector3::zeros()), |(n, s), p| (n + 1.0, s + p));
    if n < 2.0 {
        return Vector3::zeros();
    }
    let mean = sum / n;
    let cov = pts
        .map(|p| {
            let d = p - mean;
            d * d.transpose()
        })
        .sum::<Matrix3<f64>>()
        / n;
    SymmetricEigen::new(cov).eigenvalues
}

fn masked<'a>(
    pts: &'a [Vector3<f64>],
    mask: &'a [bool],
) -> impl Iterator<Item = &'a Vector3<f64>> + Clone {
    pts.iter().zip(mask).filter(|(_, &k)| k).map(|(p, _)| p)
}

fn masked_mean(pts: &[Vector3<f64>], mask: &[bool]) -> (f64, Vector3<f64>) {
    let n = mask.iter().filter(|&&k| k).count() as f64;
    (n, masked(pts, mask).sum::<Vector3<f64>>() / n.max(1.0))
}

/// Gross-outlier screen before the first fit, whose least squares a single spike can ruin: on an
/// ellipsoid with axis ratio at most `R` every sample lies within `R` times the median distance
/// of the centre; the coordinate-wise median stands in for the unknown centre, and the factor
/// `2R` leaves room for its bias under partial coverage.
fn screen_gross(pts: &[Vector3<f64>], max_axis_ratio: f64) -> Vec<bool> {
    let mut work: Vec<f64> = Vec::with_capacity(pts.len());
    let centre = Vector3::from_fn(|i, _| {
        work.clear();
        work.extend(pts.iter().map(|p| p[i]));
        median(&mut work)
    });
    work.clear();
    work.extend(pts.iter().map(|p| (p - centre).norm()));
    let limit = 2.0 * max_axis_ratio * median(&mut work.clone());
    work.iter().map(|&d| d <= limit).collect()
}

/// Parameter maps of the three models onto the full symmetric parametrisation.
///
/// Algebraic fit, in normalised coordinates `p`: the quadric `pᵀ(I + Δ)p + gᵀp + c = 0`
/// with `trace Δ = 0` (the trace fixes the quadric's scale and excludes no ellipsoid), unknowns
/// `[d1, d2, d3, d4, d5, g1, g2, g3, c]`, `Δ = [[d1, d3, d4], [d3, d2, d5], [d4, d5, −d1−d2]]`.
/// Refinement: `[u11, u22, u33, u12, u13, u23, b1, b2, b3]` of the symmetric `U` and centre `b`.
/// Each model's parameters are `T ·` the full ones.
fn alg_map<const P: usize>(model: EllipsoidModel) -> SMatrix<f64, P, 9> {
    let keep: &[usize] = match model {
        EllipsoidModel::Eye => &[5, 6, 7, 8],
        EllipsoidModel::Diag => &[0, 1, 5, 6, 7, 8],
        EllipsoidModel::Sym => &[0, 1, 2, 3, 4, 5, 6, 7, 8],
    };
    SMatrix::from_fn(|i, j| if keep[i] == j { 1.0 } else { 0.0 })
}

fn lm_map<const P: usize>(model: EllipsoidModel) -> SMatrix<f64, P, 9> {
    SMatrix::from_fn(|i, j| match model {
        // One scale u tied to u11 = u22 = u33.
        EllipsoidModel::Eye => match (i, j) {
            (0, 0..=2) => 1.0,
            (1..=3, _) if j == i + 5 => 1.0,
            _ => 0.0,
        },
        EllipsoidModel::Diag => match (i, j) {
            (0..=2, _) if j == i => 1.0,
            (3..=5, _) if j == i + 3 => 1.0,
            _ => 0.0,
        },
        EllipsoidModel::Sym => {
            if i == j {
                1.0
            } else {
                0.0
            }
        }
    })
}

fn unpack(theta9: &SVector<f64, 9>) -> (Matrix3<f64>, Vector3<f64>) {
    let t = theta9;
    let u = Matrix3::new(t[0], t[3], t[4], t[3], t[1], t[5], t[4], t[5], t[2]);
    (u, Vector3::new(t[6], t[7], t[8]))
}

fn pack(u: &Matrix3<f64>, b: &Vector3<f64>) -> SVector<f64, 9> {
    SVector::from([
        u[(0, 0)],
        u[(1, 1)],
        u[(2, 2)],
        u[(0, 1)],
        u[(0, 2)],
        u[(1, 2)],
        b[0],
        b[1],
        b[2],
    ])
}

/// Least-squares inverse of a parameter map `T` (its rows are orthogonal): `(T Tᵀ)^-1 T`.
fn map_pinv<const P: usize>(t: &SMatrix<f64, P, 9>, theta9: &SVector<f64, 9>) -> SVector<f64, P> {
    SVector::from_fn(|i, _| t.row(i).transpose().dot(theta9) / t.row(i).norm_squared())
}

/// Symmetric square root of a symmetric positive-definite matrix, or the reason it is not one.
fn sqrtm_spd(m: &Matrix3<f64>, max_axis_ratio: f64) -> Result<Matrix3<f64>, CalError> {
    let eig = SymmetricEigen::new(*m);
    let (lmin, lmax) = (eig.eigenvalues.min(), eig.eigenvalues.max());
    if !(lmin > 0.0) || !lmax.is_finite() {
        return Err(CalError::NotPositiveDefinite);
    }
    let axis_ratio = libm::sqrt(lmax / lmin);
    if !(axis_ratio <= max_axis_ratio) {
        return Err(CalError::ImplausibleSoftIron { axis_ratio });
    }
    let d = Matrix3::from_diagonal(&eig.eigenvalues.map(libm::sqrt));
    let s = eig.eigenvectors * d * eig.eigenvectors.transpose();
    Ok((s + s.transpose()) * 0.5)
}

/// Algebraic quadric fit on the masked normalised points; returns `U, b` with
/// `|U (p − b)| = 1` on the fitted ellipsoid, and the design's normalised condition number.
fn algebraic_fit<const P: usize>(
    model: EllipsoidModel,
    pts: &[Vector3<f64>],
    mask: &[bool],
    opts: &EllipsoidOptions,
) -> Result<(Matrix3<f64>, Vector3<f64>, f64), CalError> {
    let t = alg_map::<P>(model);
    let mut info = SqrtInfo::<P>::new();
    for p in masked(pts, mask) {
        let (x, y, z) = (p[0], p[1], p[2]);
        let row9 = SVector::<f64, 9>::from([
            x * x - z * z,
            y * y - z * z,
            2.0 * x * y,
            2.0 * x * z,
            2.0 * y * z,
            x,
            y,
            z,
            1.0,
        ]);
        info.add(&(t * row9), -p.norm_squared());
    }
    let cond = info.cond_normalised();
    if !(cond <= opts.max_cond) {
        return Err(CalError::IllConditioned { cond });
    }
    let d = t.transpose() * info.solve(0.0).ok_or(CalError::IllConditioned { cond })?;
    let a = Matrix3::new(
        1.0 + d[0],
        d[2],
        d[3],
        d[2],
        1.0 + d[1],
        d[4],
        d[3],
        d[4],
        1.0 - d[0] - d[1],
    );
    let g = Vector3::new(d[5], d[6], d[7]);
    let a_inv = Cholesky::new(a)
        .ok_or(CalError::NotPositiveDefinite)?
        .inverse();
    let centre = -0.5 * a_inv * g;
    let k = centre.dot(&(a * centre)) - d[8];
    if !(k > 0.0) {
        return Err(CalError::NotPositiveDefinite);
    }
    Ok((sqrtm_spd(&(a / k), opts.max_axis_ratio)?, centre, cond))
}

/// `xᵀ E_k y` for the six symmetric basis matrices `E_k` of `U` (diagonal, then the pairs 12,
/// 13, 23), the order of the full parameters.
fn sym_bilinear(x: &Vector3<f64>, y: &Vector3<f64>) -> [f64; 6] {
    [
        x[0] * y[0],
        x[1] * y[1],
        x[2] * y[2],
        x[0] * y[1] + x[1] * y[0],
        x[0] * y[2] + x[2] * y[0],
        x[1] * y[2] + x[2] * y[1],
    ]
}

/// First-order (Sampson) distance of `p` to the ellipsoid `|U(x − b)| = 1`, in the units of `p`,
/// and its gradient with respect to the full parameters: the relative residual
/// `r = |U d| − 1`, `d = p − b`, over the length `g = |U e|` of its gradient in `p`,
/// `e = U d / |U d|`. `None` at the centre.
///
/// The relative residual alone is the distance divided by the local radius, so it rewards larger
/// ellipsoids: on weakly constrained data (a band of headings) it drifts to huge, distant ones.
/// The distance weighs every direction of an ellipsoid correctly, which is what determines the
/// offset from an aircraft's band of attitudes.
fn distance_row(u: &Matrix3<f64>, b: &Vector3<f64>, p: &Vector3<f64>) -> Option<(f64, SVector<f64, 9>)> {
    let d = p - b;
    let v = u * d;
    let n = v.norm();
    let e = v / n;
    let q = u * e;
    let g = q.norm();
    if !(n > 0.0 && g > 0.0) {
        return None;
    }
    let qh = q / g;
    // ∂r = eᵀ(∂U d − U ∂b); ∂g = q̂ᵀ ∂U e + aᵀ(∂U d − U ∂b) with a = (I − e eᵀ) U q̂ / n.
    let uq = u * qh;
    let a = (uq - e * e.dot(&uq)) / n;
    let ua = u * a;
    let delta = (n - 1.0) / g;
    let (dr, dg1, dg2) = (sym_bilinear(&e, &d), sym_bilinear(&qh, &e), sym_bilinear(&a, &d));
    let row = SVector::<f64, 9>::from_fn(|k, _| {
        let (r_k, g_k) = match k {
            0..=5 => (dr[k], dg1[k] + dg2[k]),
            _ => (-q[k - 6], -ua[k - 6]),
        };
        (r_k - delta * g_k) / g
    });
    Some((delta, row))
}

/// Robust cost `Σ ρ_H(δ_i)` of the distances of the masked points ([`distance_row`]): least
/// squares, or Huber's with threshold `huber` (quadratic within, linear beyond). ∞ unless `U` is
/// positive definite.
fn cost(u: &Matrix3<f64>, b: &Vector3<f64>, pts: &[Vector3<f64>], mask: &[bool], huber: Option<f64>) -> f64 {
    if Cholesky::new(*u).is_none() {
        return f64::INFINITY;
    }
    let mut sum = 0.0;
    for p in masked(pts, mask) {
        let Some((d, _)) = distance_row(u, b, p) else {
            return f64::INFINITY;
        };
        let d = d.abs();
        sum += match huber {
            Some(c) if d > c => c * (2.0 * d - c),
            _ => d * d,
        };
    }
    sum
}

/// Levenberg-Marquardt (Marquardt's diagonal scaling) on the distances of the masked points to
/// the ellipsoid, starting from `(u, b)`; returns the refined pair, never a worse one. With
/// `huber` the cost is Huber's (iteratively reweighted), so that a block of disturbed samples
/// cannot pull a first fit far enough for the outlier test to keep them. At most `max_iter` steps.
fn lm_refine<const P: usize>(
    model: EllipsoidModel,
    pts: &[Vector3<f64>],
    mask: &[bool],
    (u0, b0): (Matrix3<f64>, Vector3<f64>),
    huber: Option<f64>,
    max_iter: usize,
) -> (Matrix3<f64>, Vector3<f64>) {
    let t = lm_map::<P>(model);
    let mut theta = map_pinv(&t, &pack(&u0, &b0));
    let (mut u, mut b) = unpack(&(t.transpose() * theta));
    let mut c = cost(&u, &b, pts, mask, huber);
    let mut mu = 1e-3;
    for _ in 0..max_iter {
        if !c.is_finite() {
            break;
        }
        let mut jtj = SMatrix::<f64, P, P>::zeros();
        let mut jtr = SVector::<f64, P>::zeros();
        for p in masked(pts, mask) {
            let Some((d, row9)) = distance_row(&u, &b, p) else {
                continue;
            };
            let h = match huber {
                Some(hc) if d.abs() > hc => hc / d.abs(),
                _ => 1.0,
            };
            let j = t * row9;
            jtj += j * j.transpose() * h;
            jtr += j * (d * h);
        }
        let mut accepted = false;
        while mu < 1e10 {
            let mut a = jtj;
            for i in 0..P {
                a[(i, i)] += mu * jtj[(i, i)].max(1e-12);
            }
            let Some(ch) = Cholesky::new(a) else {
                mu *= 10.0;
                continue;
            };
            let cand = theta - ch.solve(&jtr);
            let (uc, bc) = unpack(&(t.transpose() * cand));
            let cc = cost(&uc, &bc, pts, mask, huber);
            if cc < c {
                let step = (cand - theta).norm();
                let gain = (c - cc) / c.max(f64::MIN_POSITIVE);
                (theta, u, b, c) = (cand, uc, bc, cc);
                mu = (mu * 0.3).max(1e-12);
                accepted = true;
                if gain < 1e-12 || step < 1e-12 * theta.norm() {
                    return (u, b);
                }
                break;
            }
            mu *= 10.0;
        }
        if !accepted {
            break;
        }
    }
    (u, b)
}

/// Relative norm residuals `|U(p − b)| − 1` of all points.
fn residuals(u: &Matrix3<f64>, b: &Vector3<f64>, pts: &[Vector3<f64>]) -> Vec<f64> {
    pts.iter().map(|p| (u * (p - b)).norm() - 1.0).collect()
}

/// Coverage of the masked points calibrated by `(u, b)` (see [`EllipsoidOptions::min_coverage`]):
/// the smallest principal standard deviation of `U(p − b)`, whose norm is 1 on the ellipsoid.
fn coverage_of(u: &Matrix3<f64>, b: &Vector3<f64>, pts: &[Vector3<f64>], mask: &[bool]) -> f64 {
    let calibrated: Vec<Vector3<f64>> = masked(pts, mask).map(|p| u * (p - b)).collect();
    libm::sqrt(min_variance(&calibrated))
}

/// Absolute distances of all points to the ellipsoid ([`distance_row`]; ∞ at the centre).
fn distances(u: &Matrix3<f64>, b: &Vector3<f64>, pts: &[Vector3<f64>]) -> Vec<f64> {
    pts.iter().map(|p| distance_row(u, b, p).map_or(f64::INFINITY, |(d, _)| d.abs())).collect()
}

/// Fraction of the samples the trimmed start of the robust ellipsoid fit keeps: up to 40 %
/// disturbed samples leave it on undisturbed ones.
const TRIM_KEEP: f64 = 0.6;

fn median(v: &mut [f64]) -> f64 {
    let mid = v.len() / 2;
    let (_, m, _) = v.select_nth_unstable_by(mid, f64::total_cmp);
    *m
}

/// Ellipsoid (hard- and soft-iron) calibration of raw field samples `m` (uT, sensor frame).
///
/// 1. Degeneracy checks: enough samples for the model, all finite, spread ratio above
///    `min_spread` (samples in a plane or on a line determine no ellipsoid).
/// 2. Algebraic least-squares fit of the quadric on centred and scaled samples (QR), converted
///    to centre and the symmetric square root of the quadric matrix; rejected unless positive
///    definite with a plausible axis ratio.
/// 3. Optional Levenberg-Marquardt refinement of the norm residual `|W₁(m − b)| − ρ` with
///    `det W₁ = 1`, `ρ` the ellipsoid's mean radius (about the distance to the ellipsoid, uT),
///    parametrised as `ρ (|U(m − b)| − 1)`, `U = W₁/ρ`; the overall scale of `W` and `B` is not
///    observable from the samples alone.
/// 4. Robust mode: reject samples whose relative norm residual departs from the median by more
///    than `k_mad` robust σ (MAD), refit from the previous solution, until the inlier set is
///    stable or `max_robust_iter` rounds.
/// 5. Scale: `B = expected_strength` if given, else `det W = 1`; `Eye` has `W = I`, `B` the
///    radius.
/// 6. Acceptance: refused unless the calibrated samples explore all three dimensions of the
///    sphere (`min_coverage`, which also rejects huge spheres fitted to a small cap) and lie on
///    it (`max_rms_pct`, which rejects small spheres fitted to a noise blob).
pub fn fit_ellipsoid(
    samples: &[[f64; 3]],
    model: EllipsoidModel,
    opts: &EllipsoidOptions,
) -> Result<EllipsoidFit, CalError> {
    let n = samples.len();
    if n < model.min_samples() {
        return Err(CalError::TooFewSamples {
            needed: model.min_samples(),
            got: n,
        });
    }
    if let Some(index) = samples
        .iter()
        .position(|s| !s.iter().all(|v| v.is_finite()))
    {
        return Err(CalError::NonFinite { index });
    }
    if let Some(b) = opts.expected_strength {
        if !(b > 0.0 && b.is_finite()) {
            return Err(CalError::InvalidParameter(
                "expected_strength must be positive",
            ));
        }
    }
    if !(opts.k_mad > 0.0 && opts.min_sigma >= 0.0 && opts.max_axis_ratio >= 1.0) {
        return Err(CalError::InvalidParameter(
            "k_mad must be positive, min_sigma non-negative, max_axis_ratio at least 1",
        ));
    }
    let raw: Vec<Vector3<f64>> = samples.iter().map(|s| Vector3::from(*s)).collect();
    let mask = match opts.robust {
        true => screen_gross(&raw, opts.max_axis_ratio),
        false => alloc::vec![true; n],
    };
    let spread = spread_of(&raw, &mask);
    if !(spread >= opts.min_spread) {
        return Err(CalError::Degenerate {
            spread_ratio: spread,
        });
    }
    let kept = mask.iter().filter(|&&k| k).count();
    if kept < model.min_samples() {
        return Err(CalError::TooFewSamples {
            needed: model.min_samples(),
            got: kept,
        });
    }
    // Centre and scale for conditioning: all parameters become O(1).
    let (_, mean) = masked_mean(&raw, &mask);
    let scale = libm::sqrt(
        masked(&raw, &mask)
            .map(|m| (m - mean).norm_squared())
            .sum::<f64>()
            / kept as f64,
    );
    let pts: Vec<Vector3<f64>> = raw.iter().map(|m| (m - mean) / scale).collect();

    let fit = |mask: &[bool], start: Option<(Matrix3<f64>, Vector3<f64>)>| match model {
        EllipsoidModel::Eye => fit_once::<4>(model, &pts, mask, opts, start),
        EllipsoidModel::Diag => fit_once::<6>(model, &pts, mask, opts, start),
        EllipsoidModel::Sym => fit_once::<9>(model, &pts, mask, opts, start),
    };
    let screened = mask.clone();
    let (u1, b1, first_cond) = fit(&mask, None)?;
    let cond = first_cond.unwrap_or(f64::NAN);
    // Reject samples whose relative residual departs from the median by more than `k_mad`
    // robust σ and refit, until the inlier set settles.
    let reject = |(mut u, mut b): (Matrix3<f64>, Vector3<f64>), mut mask: Vec<bool>| -> Result<_, CalError> {
        let mut rounds = 0;
        while rounds < opts.max_robust_iter {
            let res = residuals(&u, &b, &pts);
            let mut work = res.clone();
            let med = median(&mut work);
            work.iter_mut()
                .zip(&res)
                .for_each(|(w, r)| *w = (r - med).abs());
            let sigma = (1.4826 * median(&mut work)).max(opts.min_sigma);
            let new_mask: Vec<bool> = res
                .iter()
                .map(|r| (r - med).abs() <= opts.k_mad * sigma)
                .collect();
            if new_mask == mask || new_mask.iter().filter(|&&k| k).count() < model.min_samples() {
                break;
            }
            mask = new_mask;
            rounds += 1;
            (u, b, _) = fit(&mask, Some((u, b)))?;
        }
        Ok((u, b, mask, rounds))
    };
    let (u, b, mask, rounds) = if opts.robust {
        // Two starts, the one with the smaller median distance wins: the robust first fit, and a
        // trimmed fit (the nearest TRIM_KEEP of the samples, iterated). A disturbance held through
        // a long steady stretch (an aircraft's switched load in a turn) is partly absorbed by the
        // first fit, and its residuals no longer stand out.
        let from_first = reject((u1, b1), mask)?;
        // Distances of all samples to the ellipsoid, and the `q`-quantile of the screened ones.
        let quantile = |(u, b): (Matrix3<f64>, Vector3<f64>), q: f64| {
            let d = distances(&u, &b, &pts);
            let mut work: Vec<f64> = d.iter().zip(&screened).filter(|(_, &k)| k).map(|(v, _)| *v).collect();
            let k = ((work.len() as f64 * q) as usize).min(work.len() - 1);
            let (_, &mut v, _) = work.select_nth_unstable_by(k, f64::total_cmp);
            (d, v)
        };
        let mut trimmed = Some(((u1, b1), screened.clone()));
        for _ in 0..opts.max_robust_iter {
            let Some((start, _)) = trimmed else { break };
            let (d, limit) = quantile(start, TRIM_KEEP);
            let tmask: Vec<bool> = d.iter().zip(&screened).map(|(v, &s)| s && *v <= limit).collect();
            trimmed = fit(&tmask, Some(start)).ok().map(|(u, b, _)| ((u, b), tmask));
        }
        let from_trimmed = trimmed.and_then(|(start, tmask)| reject(start, tmask).ok());
        let median_distance = |c: &(Matrix3<f64>, Vector3<f64>, Vec<bool>, usize)| quantile((c.0, c.1), 0.5).1;
        match from_trimmed {
            Some(t) if median_distance(&t) < median_distance(&from_first) => t,
            _ => from_first,
        }
    } else {
        (u1, b1, mask, 0)
    };

    // Back to sensor units: U_m = U / scale, b_m = mean + scale b.
    let u_m = u / scale;
    let offset = mean + b * scale;
    let (correction, strength) = match model {
        EllipsoidModel::Eye => (Matrix3::identity(), 1.0 / u_m[(0, 0)]),
        _ => {
            let strength = opts
                .expected_strength
                .unwrap_or_else(|| libm::cbrt(1.0 / u_m.determinant()));
            (u_m * strength, strength)
        }
    };
    let soft_iron = Cholesky::new(correction)
        .ok_or(CalError::NotPositiveDefinite)?
        .inverse();
    let soft_iron = (soft_iron + soft_iron.transpose()) * 0.5;
    let inliers = || masked(&raw, &mask);
    let calibrated: Vec<Vector3<f64>> = inliers().map(|m| correction * (m - offset)).collect();
    let coverage = coverage_of(&u, &b, &pts, &mask);
    if !(coverage >= opts.min_coverage) {
        return Err(CalError::PoorCoverage { coverage });
    }
    let before = NormStats::of(inliers().map(|m| m.norm()), strength);
    let after = NormStats::of(calibrated.iter().map(|h| h.norm()), strength);
    if !(after.rms_pct <= opts.max_rms_pct) {
        return Err(CalError::PoorFit {
            rms_pct: after.rms_pct,
        });
    }
    let values_ok = strength.is_finite()
        && offset.iter().all(|v| v.is_finite())
        && soft_iron.iter().all(|v| v.is_finite());
    if !values_ok {
        return Err(CalError::NotPositiveDefinite);
    }
    Ok(EllipsoidFit {
        model,
        offset,
        soft_iron,
        correction,
        field_strength: strength,
        before,
        after,
        n_samples: n,
        n_inliers: mask.iter().filter(|&&k| k).count(),
        spread_ratio: spread,
        coverage,
        cond,
        robust_iterations: rounds,
    })
}

/// `U`, `b` in normalised coordinates and, when the algebraic fit ran, its condition number.
type FitOnce = Result<(Matrix3<f64>, Vector3<f64>, Option<f64>), CalError>;

/// One fit on the masked points: algebraic (or warm start), then the optional refinement; the
/// refined `U` is checked again so refinement cannot produce an implausible correction.
///
/// Without a warm start the refinement is robust (Huber, threshold `k_mad · min_sigma` of the
/// radius) when `opts.robust`, and when the algebraic fit of a soft-iron model fails (a band of
/// attitudes with disturbed samples makes its quadric implausible) it starts from the sphere fit
/// instead: the distance refinement, unlike the algebraic fit, recovers the ellipsoid from there.
fn fit_once<const P: usize>(
    model: EllipsoidModel,
    pts: &[Vector3<f64>],
    mask: &[bool],
    opts: &EllipsoidOptions,
    start: Option<(Matrix3<f64>, Vector3<f64>)>,
) -> FitOnce {
    let (u0, b0, cond) = match (start, opts.refine) {
        (Some((u, b)), true) => (u, b, None),
        _ => match algebraic_fit::<P>(model, pts, mask, opts) {
            Ok((u, b, cond)) => (u, b, Some(cond)),
            Err(CalError::IllConditioned { .. } | CalError::NotPositiveDefinite | CalError::ImplausibleSoftIron { .. })
                if opts.refine && model != EllipsoidModel::Eye =>
            {
                let (u, b, cond) = algebraic_fit::<4>(EllipsoidModel::Eye, pts, mask, opts)?;
                (u, b, Some(cond))
            }
            Err(e) => return Err(e),
        },
    };
    if !opts.refine {
        return Ok((u0, b0, cond));
    }
    let huber = match start {
        None if opts.robust => Some(opts.k_mad * opts.min_sigma * libm::cbrt(1.0 / u0.determinant())),
        _ => None,
    };
    // A warm start is near its optimum unless the data leave a flat valley (a car's ring), where
    // more iterations only wander.
    let max_iter = if start.is_some() { 30 } else { 200 };
    let (u, b) = lm_refine::<P>(model, pts, mask, (u0, b0), huber, max_iter);
    sqrtm_spd(&(u * u), opts.max_axis_ratio)?;
    Ok((u, b, cond))
}

/// Automatic model choice from the number of samples `n` and the spread ratio `ρ`
/// (sqrt(λ_min/λ_max) of the sample covariance; 1 for full sphere coverage, 0.5 for a hemisphere,
/// near 0 for a vehicle that only yaws): `Sym` if `n ≥ 100` and `ρ ≥ 0.2` (an aircraft's band of
/// attitudes with ±20-30° of bank has 0.2-0.35, from which the distance refinement determines the
/// full distortion), `Diag` if `n ≥ 50` and `ρ ≥ 0.3`; otherwise `Eye`, the sphere fit, whose 4
/// parameters need the least data (and which still refuses `ρ` below
/// [`EllipsoidOptions::min_spread`]).
pub fn choose_model(samples: &[[f64; 3]]) -> EllipsoidModel {
    let (n, rho) = (samples.len(), spread_ratio(samples));
    if n >= 100 && rho >= 0.2 {
        EllipsoidModel::Sym
    } else if n >= 50 && rho >= 0.3 {
        EllipsoidModel::Diag
    } else {
        EllipsoidModel::Eye
    }
}

/// [`choose_model`], then [`fit_ellipsoid`]; when that model is ill-conditioned, not an ellipsoid
/// or implausible, fall back to the next simpler model. Input errors (too few samples, non-finite,
/// degenerate spread) are returned at once.
pub fn fit_ellipsoid_auto(
    samples: &[[f64; 3]],
    opts: &EllipsoidOptions,
) -> Result<EllipsoidFit, CalError> {
    let mut model = choose_model(samples);
    loop {
        match fit_ellipsoid(samples, model, opts) {
            Err(
                e @ (CalError::IllConditioned { .. }
                | CalError::NotPositiveDefinite
                | CalError::ImplausibleSoftIron { .. }),
            ) => match model.simpler() {
                Some(s) => model = s,
                None => return Err(e),
            },
            other => return other,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Quaternion, Rotation3, UnitQuaternion};
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    const DEG: f64 = PI / 180.0;
    /// The paper's car fit (56) A, B, C, D plus an E, rad.
    const TRUE_COEF: [f64; 5] = [0.2153, 0.1001, -0.2616, 0.0725, -0.0400];

    fn gauss(rng: &mut ChaCha8Rng) -> f64 {
        // Box-Muller; 1 − u keeps the logarithm finite.
        let (u, v): (f64, f64) = (rng.gen(), rng.gen());
        libm::sqrt(-2.0 * libm::log(1.0 - u)) * libm::cos(TWO_PI * v)
    }

    /// Headings `psi_hat` turning `turns` times at an uneven rate, and the reference heading
    /// `psi_ref = psi_hat + dpsi(psi_hat) + noise` (the model (8)-(9) read backwards).
    fn swing(rng: &mut ChaCha8Rng, n: usize, turns: f64, noise: f64) -> (Vec<f64>, Vec<f64>) {
        let psi_hat: Vec<f64> = (0..n)
            .map(|k| {
                let s = k as f64 / n as f64;
                wrap_2pi(TWO_PI * turns * s + 0.7 * libm::sin(TWO_PI * 5.0 * s) + 1.0)
            })
            .collect();
        let psi_ref = psi_hat
            .iter()
            .map(|&p| wrap_2pi(p + harmonic_correction(&TRUE_COEF, p) + noise * gauss(rng)))
            .collect();
        (psi_hat, psi_ref)
    }

    /// Largest difference of two corrections over a 1° grid of headings (rad).
    fn grid_diff(a: &[f64; 5], b: &[f64; 5]) -> f64 {
        (0..360)
            .map(|k| {
                let p = k as f64 * DEG;
                (harmonic_correction(a, p) - harmonic_correction(b, p)).abs()
            })
            .fold(0.0, f64::max)
    }

    #[test]
    fn wrap_ranges() {
        assert_eq!(wrap_pi(PI), PI);
        assert_eq!(wrap_pi(-PI), PI);
        assert!((wrap_pi(359.0 * DEG - 1.0 * DEG) - (-2.0 * DEG)).abs() < 1e-12);
        assert!((wrap_pi(1.0 * DEG - 359.0 * DEG) - 2.0 * DEG).abs() < 1e-12);
        for k in -50..50 {
            let a = k as f64 * 0.37;
            let w = wrap_2pi(a);
            assert!((0.0..TWO_PI).contains(&w));
            assert!((libm::sin(w) - libm::sin(a)).abs() < 1e-12);
            assert!((libm::cos(w) - libm::cos(a)).abs() < 1e-12);
        }
    }

    #[test]
    fn batch_recovers_coefficients() {
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        // Noise free: exact recovery, headings crossing 0/2π many times (tests the wrap of (9)).
        let (ph, pr) = swing(&mut rng, 2000, 3.3, 0.0);
        let fit = fit_harmonic(&ph, &pr, &ExcitationLimits::default()).unwrap();
        for (a, b) in fit.coefficients.iter().zip(TRUE_COEF) {
            assert!((a - b).abs() < 1e-10, "{a} vs {b}");
        }
        assert!(fit.rms_residual < 1e-10);
        assert_eq!(fit.excitation.sectors, 12);
        assert_eq!(fit.n, 2000);
        // (15) recovers the reference heading.
        for (&h, &r) in ph.iter().zip(&pr) {
            assert!(wrap_pi(fit.apply(h) - r).abs() < 1e-10);
            assert!((0.0..TWO_PI).contains(&fit.apply(h)));
        }

        // 1° reference noise: coefficient errors within 4σ of σ·sqrt(2/n).
        let sigma = 1.0 * DEG;
        let (ph, pr) = swing(&mut rng, 2000, 3.3, sigma);
        let fit = fit_harmonic(&ph, &pr, &ExcitationLimits::default()).unwrap();
        let tol = 4.0 * sigma * libm::sqrt(2.0 / 2000.0);
        let err: Vec<f64> = fit
            .coefficients
            .iter()
            .zip(TRUE_COEF)
            .map(|(a, b)| a - b)
            .collect();
        std::println!("batch coefficient errors with 1 deg noise (rad): {err:?}, tol {tol}");
        assert!(err.iter().all(|e| e.abs() < tol));
        // The residual is the noise, the uncalibrated error is the distortion.
        assert!((fit.rms_residual / sigma - 1.0).abs() < 0.1);
        let rms_model = libm::sqrt(
            ph.iter()
                .map(|&p| harmonic_correction(&TRUE_COEF, p).powi(2))
                .sum::<f64>()
                / 2000.0,
        );
        assert!((fit.rms_before - libm::hypot(rms_model, sigma)).abs() < 0.05 * rms_model);
    }

    #[test]
    fn batch_refuses_poor_data() {
        let lim = ExcitationLimits::default();
        let mut rng = ChaCha8Rng::seed_from_u64(2);
        // Straight drive: one heading with noise.
        let ph: Vec<f64> = (0..500).map(|_| 0.8 + 0.01 * gauss(&mut rng)).collect();
        let pr: Vec<f64> = ph.iter().map(|p| p + 0.1).collect();
        match fit_harmonic(&ph, &pr, &lim) {
            Err(CalError::InsufficientExcitation {
                sectors,
                largest_gap_deg,
                cond,
            }) => {
                assert_eq!(sectors, 1);
                assert_eq!(largest_gap_deg, 330.0);
                assert!(cond > 1e3);
            }
            other => panic!("{other:?}"),
        }
        // Four distinct headings, many samples each: rank deficient (sin 2ψ = 0 at all of them).
        let ph: Vec<f64> = (0..400).map(|k| (k % 4) as f64 * PI / 2.0).collect();
        let pr: Vec<f64> = ph.iter().map(|p| p + 0.1).collect();
        assert!(matches!(
            fit_harmonic(&ph, &pr, &lim),
            Err(CalError::InsufficientExcitation { sectors: 4, .. })
        ));
        // Even with the coverage test switched off the condition number refuses them.
        let loose = ExcitationLimits {
            min_sectors: 1,
            max_gap_deg: 360.0,
            ..lim
        };
        match fit_harmonic(&ph, &pr, &loose) {
            Err(CalError::InsufficientExcitation { cond, .. }) => assert!(cond > 1e6),
            other => panic!("{other:?}"),
        }
        // Half the circle, densely sampled: coverage fails (6 sectors, 180° gap).
        let ph: Vec<f64> = (0..600).map(|k| k as f64 / 600.0 * PI).collect();
        let pr: Vec<f64> = ph.clone();
        assert!(matches!(
            fit_harmonic(&ph, &pr, &lim),
            Err(CalError::InsufficientExcitation { sectors: 6, largest_gap_deg, .. })
                if largest_gap_deg == 180.0
        ));
        // Constant field (a stuck magnetometer): psi_hat constant while the vehicle turns.
        let ph = std::vec![1.2; 300];
        let pr: Vec<f64> = (0..300).map(|k| k as f64 * 0.05).collect();
        assert!(matches!(
            fit_harmonic(&ph, &pr, &lim),
            Err(CalError::InsufficientExcitation { sectors: 1, .. })
        ));
        // NaN, length, size.
        let (mut ph, pr) = swing(&mut rng, 300, 2.0, 0.01);
        ph[17] = f64::NAN;
        assert_eq!(
            fit_harmonic(&ph, &pr, &lim),
            Err(CalError::NonFinite { index: 17 })
        );
        assert_eq!(
            fit_harmonic(&ph[..10], &pr, &lim),
            Err(CalError::LengthMismatch {
                expected: 10,
                got: 300
            })
        );
        assert_eq!(
            fit_harmonic(&ph[..4], &pr[..4], &lim),
            Err(CalError::TooFewSamples { needed: 5, got: 4 })
        );
    }

    #[test]
    fn rls_without_forgetting_is_batch_least_squares() {
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let (ph, pr) = swing(&mut rng, 1500, 2.5, 2.0 * DEG);
        let cfg = RlsConfig {
            lambda: 1.0,
            ridge: 1e-12,
            ..RlsConfig::default()
        };
        let mut rls = HarmonicRls::new(cfg).unwrap();
        ph.iter().zip(&pr).for_each(|(&h, &r)| {
            rls.update(h, r);
        });
        let batch = fit_harmonic(&ph, &pr, &cfg.limits).unwrap();
        let c = rls.coefficients().unwrap();
        for (a, b) in c.iter().zip(batch.coefficients) {
            assert!((a - b).abs() < 1e-9, "{a} vs {b}");
        }
        assert!((rls.rms_residual().unwrap() - batch.rms_residual).abs() < 1e-9);
        assert_eq!(rls.excitation(), batch.excitation);
    }

    #[test]
    fn rls_converges_to_batch_after_coverage() {
        let mut rng = ChaCha8Rng::seed_from_u64(4);
        // 400 samples driving straight (heading 40° ± 1°), then 3000 turning 4 times; reference
        // noise 1.5°, magnetic heading noise 0.5°.
        let mut ph: Vec<f64> = (0..400)
            .map(|_| 40.0 * DEG + 1.0 * DEG * gauss(&mut rng))
            .collect();
        let (turn_h, _) = swing(&mut rng, 3000, 4.0, 0.0);
        ph.extend(turn_h.iter().map(|p| p + 40.0 * DEG - 1.0));
        let pr: Vec<f64> = ph
            .iter()
            .map(|&p| p + harmonic_correction(&TRUE_COEF, p) + 1.5 * DEG * gauss(&mut rng))
            .collect();
        let ph: Vec<f64> = ph.iter().map(|p| p + 0.5 * DEG * gauss(&mut rng)).collect();
        let batch = fit_harmonic(&ph, &pr, &ExcitationLimits::default()).unwrap();

        let mut rls = HarmonicRls::new(RlsConfig::default()).unwrap();
        let mut visited = [0usize; N_SECTORS];
        let (mut first_pass, mut converged_at, mut within_at) = (None, None, None);
        let (mut worst_after_pass, mut worst_after_converged) = (0.0_f64, 0.0_f64);
        for (k, (&h, &r)) in ph.iter().zip(&pr).enumerate() {
            let st = rls.update(h, r);
            visited[sector_of(h)] += 1;
            let seen = visited.iter().filter(|&&c| c >= 3).count();
            match st {
                RlsStatus::InsufficientExcitation { .. } => {
                    assert!(
                        first_pass.is_none(),
                        "excitation lapsed at {k} while turning"
                    );
                    assert!(rls.coefficients().is_none());
                    assert!(rls.apply(h).is_none());
                }
                RlsStatus::Updating | RlsStatus::Converged => {
                    // Forgetting only removes information: never passes before 8 sectors seen.
                    assert!(seen >= 8, "passed at {k} with {seen} sectors seen");
                    first_pass.get_or_insert(k);
                    let d = grid_diff(&rls.coefficients().unwrap(), &batch.coefficients);
                    worst_after_pass = worst_after_pass.max(d);
                    if d <= 0.5 * DEG {
                        within_at.get_or_insert(k);
                    } else {
                        within_at = None;
                    }
                    if st == RlsStatus::Converged {
                        converged_at.get_or_insert(k);
                    }
                    if converged_at.is_some() {
                        worst_after_converged = worst_after_converged.max(d);
                    }
                }
                RlsStatus::NonFinite => panic!("finite input refused"),
            }
            if k == 399 {
                assert!(matches!(
                    st,
                    RlsStatus::InsufficientExcitation { sectors: 1, .. }
                ));
            }
        }
        let (first_pass, within_at) = (first_pass.unwrap(), within_at.unwrap());
        let converged_at = converged_at.unwrap();
        std::println!(
            "RLS: coverage passes at sample {first_pass}, within 0.5 deg of batch from {within_at}, \
             Converged from {converged_at}; worst grid diff after pass {:.3} deg, after Converged \
             {:.3} deg, final {:.3} deg",
            worst_after_pass / DEG,
            worst_after_converged / DEG,
            grid_diff(&rls.coefficients().unwrap(), &batch.coefficients) / DEG
        );
        // The first estimates extrapolate into the last empty arc (≤ 90°): within 1°, then
        // within 0.5° once converged, and the test's 0.2° uncertainty bound is honest.
        assert!(first_pass > 400);
        assert!(
            worst_after_pass < 1.0 * DEG,
            "worst {} deg",
            worst_after_pass / DEG
        );
        assert!(worst_after_converged < 0.5 * DEG);
        assert!(converged_at - first_pass < 500);
        assert_eq!(rls.status(), RlsStatus::Converged);
        assert!(rls.correction_sigma().unwrap() < 0.2 * DEG);
        assert!(grid_diff(&rls.coefficients().unwrap(), &TRUE_COEF) < 0.5 * DEG);
    }

    #[test]
    fn rls_refuses_nan_and_holds_through_straight_drive() {
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        let (ph, pr) = swing(&mut rng, 2000, 3.0, 1.0 * DEG);
        let mut rls = HarmonicRls::new(RlsConfig::default()).unwrap();
        // NaN before any data: refused, still no coefficients.
        assert_eq!(rls.update(f64::NAN, 0.0), RlsStatus::NonFinite);
        assert_eq!(rls.updates(), 0);
        ph.iter().zip(&pr).for_each(|(&h, &r)| {
            rls.update(h, r);
        });
        let before = rls.clone();
        assert_eq!(rls.update(0.3, f64::INFINITY), RlsStatus::NonFinite);
        assert_eq!(rls.update(f64::NAN, 0.3), RlsStatus::NonFinite);
        assert_eq!(rls.coefficients(), before.coefficients());
        assert_eq!(rls.updates(), before.updates());
        assert_eq!(rls.effective_samples(), before.effective_samples());
        assert_eq!(rls.status(), before.status());

        // A long straight drive forgets the other headings: excitation lapses, the last
        // well-determined coefficients are held.
        let mut last_good = rls.coefficients().unwrap();
        let mut lapsed = false;
        for _ in 0..20000 {
            let h = 2.0 + 0.5 * DEG * gauss(&mut rng);
            match rls.update(
                h,
                h + harmonic_correction(&TRUE_COEF, h) + DEG * gauss(&mut rng),
            ) {
                RlsStatus::InsufficientExcitation { .. } => {
                    lapsed = true;
                    assert_eq!(rls.coefficients(), Some(last_good));
                }
                _ => {
                    assert!(!lapsed, "excitation came back while driving straight");
                    last_good = rls.coefficients().unwrap();
                }
            }
        }
        assert!(lapsed);
        assert!(grid_diff(&last_good, &TRUE_COEF) < 1.0 * DEG);
    }

    #[test]
    fn rls_straight_drive_and_few_headings_never_publish() {
        let mut rng = ChaCha8Rng::seed_from_u64(6);
        let mut rls = HarmonicRls::new(RlsConfig::default()).unwrap();
        for _ in 0..3000 {
            let h = 0.8 + 0.01 * gauss(&mut rng);
            let st = rls.update(h, h + 0.2);
            // Zero sectors until the first holds 3 samples, then one.
            assert!(
                matches!(st, RlsStatus::InsufficientExcitation { sectors, .. } if sectors <= 1)
            );
        }
        assert!(rls.coefficients().is_none());
        // Four headings visited in turn, many times.
        let mut rls = HarmonicRls::new(RlsConfig::default()).unwrap();
        for k in 0..3000 {
            let h = (k / 50 % 4) as f64 * PI / 2.0 + 0.2;
            assert!(matches!(
                rls.update(h, h + 0.1),
                RlsStatus::InsufficientExcitation { sectors, .. } if sectors <= 4
            ));
        }
        assert!(rls.coefficients().is_none());
        assert!(HarmonicRls::new(RlsConfig {
            lambda: 1.5,
            ..RlsConfig::default()
        })
        .is_err());
        assert!(HarmonicRls::new(RlsConfig {
            ridge: 0.0,
            ..RlsConfig::default()
        })
        .is_err());
    }

    // ---------------------------------------------------------------- ellipsoid

    /// Earth field at the Tabriz site, NED (uT), SCENARIOS.md.
    const EARTH: [f64; 3] = [26.4, 2.7, 39.9];

    fn random_rotation(rng: &mut ChaCha8Rng) -> Rotation3<f64> {
        let q = Quaternion::new(gauss(rng), gauss(rng), gauss(rng), gauss(rng));
        UnitQuaternion::from_quaternion(q).to_rotation_matrix()
    }

    fn soft_iron_true() -> Matrix3<f64> {
        Matrix3::new(1.06, 0.05, -0.03, 0.05, 0.95, 0.07, -0.03, 0.07, 1.02)
    }

    fn hard_iron_true() -> Vector3<f64> {
        Vector3::new(12.0, -8.5, 17.0)
    }

    /// Samples `m = S C_n^b h_n + b + noise` over uniformly random orientations.
    fn cloud(
        rng: &mut ChaCha8Rng,
        n: usize,
        s: &Matrix3<f64>,
        b: &Vector3<f64>,
        noise: f64,
    ) -> Vec<[f64; 3]> {
        let h = Vector3::from(EARTH);
        (0..n)
            .map(|_| {
                let e = Vector3::new(gauss(rng), gauss(rng), gauss(rng)) * noise;
                (s * (random_rotation(rng).inverse() * h) + b + e).into()
            })
            .collect()
    }

    fn rel_err_v(a: &Vector3<f64>, b: &Vector3<f64>) -> f64 {
        (a - b).norm() / b.norm()
    }

    fn rel_err_m(a: &Matrix3<f64>, b: &Matrix3<f64>) -> f64 {
        (a - b).norm() / b.norm()
    }

    fn strength() -> f64 {
        Vector3::from(EARTH).norm()
    }

    #[test]
    fn ellipsoid_sym_recovers_hard_and_soft_iron() {
        let mut rng = ChaCha8Rng::seed_from_u64(10);
        let (s, b) = (soft_iron_true(), hard_iron_true());
        let known = EllipsoidOptions {
            expected_strength: Some(strength()),
            ..Default::default()
        };
        // Noise free: exact up to rounding, with and without refinement.
        let data = cloud(&mut rng, 300, &s, &b, 0.0);
        for refine in [false, true] {
            let fit = fit_ellipsoid(
                &data,
                EllipsoidModel::Sym,
                &EllipsoidOptions { refine, ..known },
            )
            .unwrap();
            assert!(rel_err_v(&fit.offset, &b) < 1e-8, "{}", fit.offset);
            assert!(rel_err_m(&fit.soft_iron, &s) < 1e-8, "{}", fit.soft_iron);
            assert!((fit.correction * fit.soft_iron - Matrix3::identity()).norm() < 1e-10);
            assert!(fit.after.max_pct < 1e-6);
            assert_eq!(fit.n_inliers, 300);
        }
        // Noise 0.125 uT (the scenario's magnetometer): errors far inside 5 %.
        let data = cloud(&mut rng, 2000, &s, &b, 0.125);
        let fit = fit_ellipsoid(&data, EllipsoidModel::Sym, &known).unwrap();
        let (eb, es) = (rel_err_v(&fit.offset, &b), rel_err_m(&fit.soft_iron, &s));
        std::println!("sym fit, 0.125 uT noise: offset error {eb:.2e}, soft-iron error {es:.2e}");
        assert!(eb < 0.005 && es < 0.005);
        // The residual norm spread is the noise; before calibration it is the distortion.
        let noise_pct = 100.0 * 0.125 / strength();
        assert!(fit.after.rms_pct < 1.3 * noise_pct && fit.after.rms_pct > 0.7 * noise_pct);
        assert!(fit.before.std_pct > 10.0);
        assert!(fit.n_inliers > 1950);
        // The calibrated field has the known norm.
        let mean_norm = data
            .iter()
            .map(|m| fit.apply(&Vector3::from(*m)).norm())
            .sum::<f64>()
            / data.len() as f64;
        assert!((mean_norm / strength() - 1.0).abs() < 1e-3);
    }

    #[test]
    fn ellipsoid_scale_without_known_strength() {
        // det W = 1: S and B are the true ones up to the scale det(S)^(1/3).
        let mut rng = ChaCha8Rng::seed_from_u64(11);
        let (s, b) = (soft_iron_true(), hard_iron_true());
        let data = cloud(&mut rng, 500, &s, &b, 0.0);
        let fit = fit_ellipsoid(&data, EllipsoidModel::Sym, &EllipsoidOptions::default()).unwrap();
        let k = libm::cbrt(s.determinant());
        assert!((fit.correction.determinant() - 1.0).abs() < 1e-10);
        assert!((fit.field_strength / (k * strength()) - 1.0).abs() < 1e-8);
        assert!(rel_err_m(&(fit.soft_iron * k), &s) < 1e-8);
        assert!(rel_err_v(&fit.offset, &b) < 1e-8);
    }

    #[test]
    fn ellipsoid_reduced_models() {
        let mut rng = ChaCha8Rng::seed_from_u64(12);
        let b = hard_iron_true();
        // Sphere: offset and radius, W = I.
        let data = cloud(&mut rng, 50, &Matrix3::identity(), &b, 0.0);
        let fit = fit_ellipsoid(&data, EllipsoidModel::Eye, &EllipsoidOptions::default()).unwrap();
        assert!(rel_err_v(&fit.offset, &b) < 1e-10);
        assert!((fit.field_strength - strength()).abs() < 1e-8);
        assert_eq!(fit.correction, Matrix3::identity());
        // Axis-aligned ellipsoid.
        let sd = Matrix3::from_diagonal(&Vector3::new(1.07, 0.94, 1.01));
        let known = EllipsoidOptions {
            expected_strength: Some(strength()),
            ..Default::default()
        };
        let data = cloud(&mut rng, 100, &sd, &b, 0.0);
        let fit = fit_ellipsoid(&data, EllipsoidModel::Diag, &known).unwrap();
        assert!(rel_err_v(&fit.offset, &b) < 1e-10);
        assert!(rel_err_m(&fit.soft_iron, &sd) < 1e-10);
        assert_eq!(fit.correction[(0, 1)], 0.0);
        // A reduced model on fully distorted data leaves a residual the full one removes.
        let data = cloud(&mut rng, 500, &soft_iron_true(), &b, 0.0);
        let eye = fit_ellipsoid(&data, EllipsoidModel::Eye, &known).unwrap();
        let diag = fit_ellipsoid(&data, EllipsoidModel::Diag, &known).unwrap();
        let sym = fit_ellipsoid(&data, EllipsoidModel::Sym, &known).unwrap();
        assert!(
            eye.after.rms_pct > diag.after.rms_pct && diag.after.rms_pct > 1e3 * sym.after.rms_pct
        );
        // Minimum sample counts per model.
        for (model, need) in [
            (EllipsoidModel::Eye, 4),
            (EllipsoidModel::Diag, 6),
            (EllipsoidModel::Sym, 9),
        ] {
            assert_eq!(
                fit_ellipsoid(&data[..need - 1], model, &known).unwrap_err(),
                CalError::TooFewSamples {
                    needed: need,
                    got: need - 1
                }
            );
            assert!(fit_ellipsoid(
                &data[..need + 2],
                model,
                &EllipsoidOptions {
                    robust: false,
                    ..known
                }
            )
            .is_ok());
        }
    }

    #[test]
    fn heading_coverage_counts_sectors_and_the_widest_gap() {
        let deg = core::f64::consts::PI / 180.0;
        // Sectors 0, 1 and 6 with 3 samples each, sector 9 with 2 (below the weight): the widest
        // empty run is sectors 7-11 (5 sectors, 150°).
        let mut psi: Vec<f64> = [5.0, 35.0, 185.0].iter().flat_map(|&a| [a * deg; 3]).collect();
        psi.extend([275.0 * deg, 276.0 * deg, -355.0 * deg]);
        assert_eq!(heading_coverage(&psi, 3.0), (3, 150.0));
        // With the same rule as the batch fit's excitation test.
        let turn: Vec<f64> = (0..360).map(|k| k as f64 * deg).collect();
        let fit = fit_harmonic(&turn, &turn, &ExcitationLimits::default()).unwrap();
        assert_eq!(heading_coverage(&turn, 3.0), (fit.excitation.sectors, fit.excitation.largest_gap_deg));
        assert_eq!(heading_coverage(&[], 1.0), (0, 360.0));
    }

    #[test]
    fn distance_gradient_matches_finite_differences() {
        let u = Matrix3::new(0.9, 0.05, -0.02, 0.05, 1.1, 0.03, -0.02, 0.03, 1.0);
        let b = Vector3::new(0.1, -0.2, 0.05);
        let p = Vector3::new(0.7, 0.4, -0.6);
        let (d0, row) = distance_row(&u, &b, &p).unwrap();
        // The distance is first order: for a point on the sphere |p − b| = r about a unit-U
        // centre it is |p − b| − 1 exactly.
        let (dr, _) = distance_row(&Matrix3::identity(), &b, &p).unwrap();
        assert!((dr - ((p - b).norm() - 1.0)).abs() < 1e-15);
        let theta = pack(&u, &b);
        for k in 0..9 {
            let h = 1e-6;
            let mut tp = theta;
            let mut tm = theta;
            tp[k] += h;
            tm[k] -= h;
            let (up, bp) = unpack(&tp);
            let (um, bm) = unpack(&tm);
            let fd = (distance_row(&up, &bp, &p).unwrap().0 - distance_row(&um, &bm, &p).unwrap().0) / (2.0 * h);
            assert!((fd - row[k]).abs() < 1e-8 * (1.0 + fd.abs()), "parameter {k}: {fd} vs {}", row[k]);
        }
        assert!(d0.is_finite());
    }

    #[test]
    fn ellipsoid_from_a_band_of_attitudes_with_a_disturbed_block() {
        // An aircraft's calibration data: every heading, roll and pitch within ±25° (a band of the
        // sphere around the dip cone, coverage about 0.1), and a 10 % block with a switched
        // load adding 5 uT in the body frame. The algebraic quadric of such data is implausible;
        // the distance refinement from the sphere recovers the distortion.
        let mut rng = ChaCha8Rng::seed_from_u64(21);
        let (s, b) = (soft_iron_true(), hard_iron_true());
        let h = Vector3::from(EARTH);
        let n = 6000;
        let data: Vec<[f64; 3]> = (0..n)
            .map(|k| {
                let yaw = TWO_PI * k as f64 / 750.0;
                let (roll, pitch) = (0.44 * libm::sin(k as f64 * 0.013), 0.3 * libm::sin(k as f64 * 0.0071 + 1.0));
                let c_bn = Rotation3::from_euler_angles(roll, pitch, yaw);
                let load = if (2000..2600).contains(&k) { Vector3::new(3.0, -4.0, 0.0) } else { Vector3::zeros() };
                let e = Vector3::new(gauss(&mut rng), gauss(&mut rng), gauss(&mut rng)) * 0.125;
                (s * (c_bn.inverse() * h) + b + load + e).into()
            })
            .collect();
        let opts = EllipsoidOptions {
            expected_strength: Some(strength()),
            min_coverage: 0.05,
            ..Default::default()
        };
        let fit = fit_ellipsoid(&data, EllipsoidModel::Sym, &opts).unwrap();
        assert!(rel_err_v(&fit.offset, &b) < 0.02, "offset {:?}", fit.offset);
        assert!(rel_err_m(&fit.soft_iron, &s) < 0.005, "soft iron {}", fit.soft_iron);
        assert!(fit.n_inliers <= n - 500, "the disturbed block is rejected: {} inliers", fit.n_inliers);
    }

    #[test]
    fn ellipsoid_robust_to_outliers() {
        let mut rng = ChaCha8Rng::seed_from_u64(13);
        let (s, b) = (soft_iron_true(), hard_iron_true());
        let known = EllipsoidOptions {
            expected_strength: Some(strength()),
            ..Default::default()
        };
        let mut data = cloud(&mut rng, 2000, &s, &b, 0.125);
        // 5 % disturbed: 5-15 uT along the current field direction (a passing truck adds to the
        // field), and three gross spikes.
        for k in (0..2000).step_by(20) {
            let m = Vector3::from(data[k]);
            let d = (m - b).normalize() * rng.gen_range(5.0..15.0);
            data[k] = (m + d).into();
        }
        let plain_opts = EllipsoidOptions {
            robust: false,
            ..known
        };
        let plain = fit_ellipsoid(&data, EllipsoidModel::Sym, &plain_opts).unwrap();
        // Three gross spikes on top: the plain fit is wild and refused, the robust one is not.
        let mut spiked = data.clone();
        for k in [7, 333, 1501] {
            spiked[k] = [400.0, -300.0, 250.0];
        }
        assert!(matches!(
            fit_ellipsoid(&spiked, EllipsoidModel::Sym, &plain_opts),
            Err(CalError::ImplausibleSoftIron { .. } | CalError::NotPositiveDefinite)
        ));
        for (name, d) in [("disturbed", &data), ("disturbed+spikes", &spiked)] {
            let robust = fit_ellipsoid(d, EllipsoidModel::Sym, &known).unwrap();
            let (eb, es) = (
                rel_err_v(&robust.offset, &b),
                rel_err_m(&robust.soft_iron, &s),
            );
            let (pb, ps) = (
                rel_err_v(&plain.offset, &b),
                rel_err_m(&plain.soft_iron, &s),
            );
            std::println!(
                "5 % outliers ({name}): robust offset {eb:.2e} soft {es:.2e} ({} inliers, {} \
                 rounds); plain (no spikes) offset {pb:.2e} soft {ps:.2e}",
                robust.n_inliers,
                robust.robust_iterations
            );
            assert!(eb < 0.01 && es < 0.01);
            assert!(pb > 3.0 * eb && ps > 3.0 * es);
            assert!(robust.n_inliers <= 2000 - 100 && robust.n_inliers > 1850);
        }
    }

    #[test]
    fn ellipsoid_refuses_degenerate_data() {
        let mut rng = ChaCha8Rng::seed_from_u64(14);
        let b = hard_iron_true();
        let opts = EllipsoidOptions::default();
        // Level driving: the body yaws only, so the samples lie on a circle in a plane.
        let h = Vector3::from(EARTH);
        let planar: Vec<[f64; 3]> = (0..500)
            .map(|k| {
                let r = Rotation3::from_axis_angle(&Vector3::z_axis(), k as f64 * 0.05);
                let e = Vector3::new(gauss(&mut rng), gauss(&mut rng), gauss(&mut rng)) * 0.125;
                (r.inverse() * h + b + e).into()
            })
            .collect();
        for model in [
            EllipsoidModel::Eye,
            EllipsoidModel::Diag,
            EllipsoidModel::Sym,
        ] {
            assert!(matches!(
                fit_ellipsoid(&planar, model, &opts),
                Err(CalError::Degenerate { spread_ratio }) if spread_ratio < 0.02
            ));
        }
        assert!(matches!(
            fit_ellipsoid_auto(&planar, &opts),
            Err(CalError::Degenerate { .. })
        ));
        // Constant field: zero spread.
        let constant = std::vec![[10.0, 20.0, 30.0]; 100];
        assert!(matches!(
            fit_ellipsoid(&constant, EllipsoidModel::Eye, &opts),
            Err(CalError::Degenerate { .. })
        ));
        // Non-finite.
        let mut data = cloud(&mut rng, 100, &soft_iron_true(), &b, 0.1);
        data[42][1] = f64::NAN;
        assert_eq!(
            fit_ellipsoid(&data, EllipsoidModel::Sym, &opts),
            Err(CalError::NonFinite { index: 42 })
        );
        // A hyperboloid x² + y² − z²/4 = 1 is not an ellipsoid.
        let hyper: Vec<[f64; 3]> = (0..400)
            .map(|k| {
                let (a, t) = (k as f64 * 0.7, -1.0 + 2.0 * (k as f64 / 400.0));
                let r = libm::sqrt(1.0 + t * t);
                [30.0 * r * libm::cos(a), 30.0 * r * libm::sin(a), 60.0 * t]
            })
            .collect();
        let r = fit_ellipsoid(
            &hyper,
            EllipsoidModel::Sym,
            &EllipsoidOptions {
                robust: false,
                ..opts
            },
        );
        // The algebraic quadric is indefinite; the refinement from the sphere cannot make an
        // ellipsoid of it either.
        assert!(matches!(r, Err(CalError::NotPositiveDefinite | CalError::ImplausibleSoftIron { .. })), "{r:?}");
        // A strongly elongated ellipsoid is refused as implausible soft iron.
        let long = Matrix3::from_diagonal(&Vector3::new(4.0, 1.0, 1.0));
        let data = cloud(&mut rng, 300, &long, &b, 0.0);
        assert!(matches!(
            fit_ellipsoid(&data, EllipsoidModel::Sym, &opts),
            Err(CalError::ImplausibleSoftIron { axis_ratio }) if (axis_ratio - 4.0).abs() < 1e-6
        ));
    }

    #[test]
    fn automatic_model_choice() {
        let mut rng = ChaCha8Rng::seed_from_u64(15);
        let (s, b) = (soft_iron_true(), hard_iron_true());
        let full = cloud(&mut rng, 400, &s, &b, 0.1);
        assert_eq!(choose_model(&full), EllipsoidModel::Sym);
        assert_eq!(choose_model(&full[..60]), EllipsoidModel::Diag);
        assert_eq!(choose_model(&full[..30]), EllipsoidModel::Eye);
        let fit = fit_ellipsoid_auto(&full, &EllipsoidOptions::default()).unwrap();
        assert_eq!(fit.model, EllipsoidModel::Sym);
        // A vehicle yawing through all headings with ±A° of pitch and roll.
        let h = Vector3::from(EARTH);
        let drive = |amp: f64| -> Vec<[f64; 3]> {
            (0..2000)
                .map(|k| {
                    let t = k as f64;
                    let r = Rotation3::from_euler_angles(
                        amp * DEG * libm::sin(t * 0.013),
                        amp * DEG * libm::sin(t * 0.0071),
                        t * 0.01,
                    );
                    (s * (r.inverse() * h) + b).into()
                })
                .collect()
        };
        // ±5°: too flat for any 3-D fit, refused rather than fitted.
        let flat = drive(5.0);
        for model in [EllipsoidModel::Eye, EllipsoidModel::Sym] {
            assert!(matches!(
                fit_ellipsoid(&flat, model, &EllipsoidOptions::default()),
                Err(CalError::PoorCoverage { coverage }) if coverage < 0.05
            ));
        }
        // ±15° and ±18°: spread 0.2-0.3, enough for the full model, which recovers the
        // distortion (the sphere alone would leave a coverage below 0.1 at ±15°).
        let known = EllipsoidOptions { expected_strength: Some(strength()), ..Default::default() };
        for amp in [15.0, 18.0] {
            let car = drive(amp);
            let rho = spread_ratio(&car);
            assert!((0.2..0.3).contains(&rho), "spread {rho}");
            assert_eq!(choose_model(&car), EllipsoidModel::Sym);
            let fit = fit_ellipsoid_auto(&car, &known).unwrap();
            assert_eq!(fit.model, EllipsoidModel::Sym);
            assert!(fit.coverage >= 0.1 && fit.after.rms_pct < fit.before.rms_pct);
            assert!(rel_err_v(&fit.offset, &b) < 1e-3 && rel_err_m(&fit.soft_iron, &s) < 1e-4, "{:?} {}", fit.offset, fit.soft_iron);
        }
        // A stationary sensor: an isotropic noise blob has spread ratio near 1, and a small
        // sphere through it fits badly.
        let mut rng = ChaCha8Rng::seed_from_u64(16);
        let blob: Vec<[f64; 3]> = (0..500)
            .map(|_| {
                [
                    20.0 + gauss(&mut rng),
                    -5.0 + gauss(&mut rng),
                    40.0 + gauss(&mut rng),
                ]
            })
            .collect();
        assert!(spread_ratio(&blob) > 0.8);
        assert!(matches!(
            fit_ellipsoid_auto(&blob, &EllipsoidOptions::default()),
            Err(CalError::PoorFit { rms_pct }) if rms_pct > 20.0
        ));
    }
}
