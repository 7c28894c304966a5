//! Harmonic ("swinging") calibration of the heading: the five-term model, its batch and
//! recursive fits and the heading-coverage test they share.

use crate::math::real::Real;
use crate::math::real::consts::PI;
use nalgebra::SVector;

use super::lsq::*;
use super::*;

// ---------------------------------------------------------------------------------------------
// Harmonic (swinging) calibration
// ---------------------------------------------------------------------------------------------

/// Number of heading sectors of the coverage test.
pub const N_SECTORS: usize = 12;
/// Width of one heading sector (deg).
pub const SECTOR_WIDTH_DEG: Real = 360.0 / N_SECTORS as Real;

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
    pub max_gap_deg: Real,
    /// Maximum condition number of the column-normalised regression matrix (default 10).
    pub max_cond: Real,
    /// A sector counts as occupied when it holds at least this (forgotten) weight of samples
    /// (default 3, so a single stray heading does not count).
    pub min_sector_weight: Real,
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
    pub largest_gap_deg: Real,
    /// Condition number of the column-normalised regression matrix (∞ if rank deficient).
    pub cond: Real,
}

impl Excitation {
    pub(super) fn from_parts(weights: &[Real; N_SECTORS], min_weight: Real, cond: Real) -> Self {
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
            largest_gap_deg: gap as Real * SECTOR_WIDTH_DEG,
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

pub(super) fn sector_of(psi: Real) -> usize {
    let k = (wrap_2pi(psi) / (TWO_PI / N_SECTORS as Real)) as usize;
    k.min(N_SECTORS - 1)
}

/// Heading coverage of the headings `psi` (rad): the occupied 30° sectors (a sector counts with
/// at least `min_sector_weight` samples) and the largest circular run of empty ones (deg), the
/// sector rule of the harmonic fit's excitation test, for other fits that need headings round the
/// circle.
pub fn heading_coverage(psi: &[Real], min_sector_weight: Real) -> (usize, Real) {
    let mut weights = [0.0; N_SECTORS];
    for &p in psi {
        weights[sector_of(p)] += 1.0;
    }
    let e = Excitation::from_parts(&weights, min_sector_weight, 0.0);
    (e.sectors, e.largest_gap_deg)
}

/// Regression row (10): `[1, sin ψ̂, cos ψ̂, sin 2ψ̂, cos 2ψ̂]`.
pub fn harmonic_regressor(psi_hat: Real) -> [Real; 5] {
    let (s, c) = (libm::Libm::<Real>::sin(psi_hat), libm::Libm::<Real>::cos(psi_hat));
    [1.0, s, c, 2.0 * s * c, c * c - s * s]
}

/// Heading correction (8) `A + B sin ψ̂ + C cos ψ̂ + D sin 2ψ̂ + E cos 2ψ̂` (rad) for coefficients
/// `[A, B, C, D, E]` (rad).
pub fn harmonic_correction(coefficients: &[Real; 5], psi_hat: Real) -> Real {
    let h = harmonic_regressor(psi_hat);
    h.iter().zip(coefficients).map(|(a, b)| a * b).sum()
}

/// Calibrated heading (15), wrapped to [0, 2π).
pub fn harmonic_apply(coefficients: &[Real; 5], psi_hat: Real) -> Real {
    wrap_2pi(psi_hat + harmonic_correction(coefficients, psi_hat))
}

/// Result of [`fit_harmonic`].
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct HarmonicFit {
    /// `[A, B, C, D, E]` of (8), rad.
    pub coefficients: [Real; 5],
    /// RMS of the heading error after calibration on the fitted data (rad).
    pub rms_residual: Real,
    /// RMS of the uncalibrated heading error `wrap(psi_ref − psi_hat)` (rad).
    pub rms_before: Real,
    /// Number of samples fitted.
    pub n: usize,
    /// Excitation of the fitted data.
    pub excitation: Excitation,
}

impl HarmonicFit {
    /// Heading correction (8) at `psi_hat` (rad).
    pub fn correction(&self, psi_hat: Real) -> Real {
        harmonic_correction(&self.coefficients, psi_hat)
    }

    /// Calibrated heading (15) in [0, 2π) (rad).
    pub fn apply(&self, psi_hat: Real) -> Real {
        harmonic_apply(&self.coefficients, psi_hat)
    }
}

/// Batch least-squares harmonic calibration (11): `psi_hat` the tilt-compensated magnetic heading,
/// `psi_ref` the reference heading (rad), paired sample by sample. The excitation test runs before
/// the fit; the least-squares problem is solved by QR (Givens), not by the normal equations.
pub fn fit_harmonic(
    psi_hat: &[Real],
    psi_ref: &[Real],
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
        rms_residual: libm::Libm::<Real>::sqrt(info.rss.max(0.0) / n as Real),
        rms_before: libm::Libm::<Real>::sqrt(sum_sq / n as Real),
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
    pub lambda: Real,
    /// Tikhonov regularisation (rad⁻² information units) added at every solve and never forgotten:
    /// equivalent to `P0 = I/ridge` without the windup of `P` under forgetting. Each row adds
    /// about 1-3 units, so the default 1e-3 is negligible once the coverage test passes.
    pub ridge: Real,
    /// Excitation test (shared with the batch fit).
    pub limits: ExcitationLimits,
    /// `Converged` when the 1-σ bound of the heading-correction uncertainty, over all headings, is
    /// at most this (rad; default 0.2°).
    pub converged_sigma: Real,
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
        largest_gap_deg: Real,
        cond: Real,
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
#[derive(Clone, Copy, Debug)]
pub struct HarmonicRls {
    cfg: RlsConfig,
    info: SqrtInfo<5>,
    sector_weights: [Real; N_SECTORS],
    published: Option<[Real; 5]>,
    sigma: Option<Real>,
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
        let excitation = Excitation::from_parts(&[0.0; N_SECTORS], 1.0, Real::INFINITY);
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
    pub fn update(&mut self, psi_hat: Real, psi_ref: Real) -> RlsStatus {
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
    fn correction_sigma_now(&self) -> Real {
        let dof = self.info.weight - 5.0;
        let smin = self.info.sigma_min();
        if !(dof > 0.0 && smin > 0.0) {
            return Real::INFINITY;
        }
        let var = self.info.rss.max(0.0) / dof;
        libm::Libm::<Real>::sqrt(3.0 * var) / smin
    }

    /// The coefficients `[A, B, C, D, E]` (rad): `None` until the excitation test has passed once.
    /// When the excitation later lapses (a long straight drive forgets the other headings), the
    /// last coefficients published under sufficient excitation are held, never a poorly
    /// determined update.
    pub fn coefficients(&self) -> Option<[Real; 5]> {
        self.published
    }

    /// Calibrated heading (15) with the published coefficients, `None` before excitation.
    pub fn apply(&self, psi_hat: Real) -> Option<Real> {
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
    pub fn correction_sigma(&self) -> Option<Real> {
        self.sigma
    }

    /// Number of accepted updates.
    pub fn updates(&self) -> u64 {
        self.updates
    }

    /// Effective (forgotten) number of samples `Σ λ^(n−i)`.
    pub fn effective_samples(&self) -> Real {
        self.info.weight
    }

    /// Weighted RMS residual of the current least-squares solution (rad), `None` before any data.
    pub fn rms_residual(&self) -> Option<Real> {
        (self.info.weight > 0.0).then(|| libm::Libm::<Real>::sqrt(self.info.rss.max(0.0) / self.info.weight))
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
