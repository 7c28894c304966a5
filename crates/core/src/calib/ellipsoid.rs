//! Ellipsoid (attitude-independent) calibration of the field vector, fitted robustly by the
//! scheme of every field calibration ([`robust_fit`]), with automatic model choice.

use crate::math::real::Real;
use alloc::vec::Vec;
use nalgebra::{Cholesky, Matrix3, SMatrix, SVector, SymmetricEigen, Vector3};

use super::lsq::*;
use super::robust::{median, robust_fit, RobustOptions};
use crate::math::fmath::fabs;
use super::*;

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
    pub rms_pct: Real,
    /// Standard deviation of `|h|/B` (%).
    pub std_pct: Real,
    /// Maximum of `||h| − B|/B` (%).
    pub max_pct: Real,
}

impl NormStats {
    pub(super) fn of(norms: impl Iterator<Item = Real>, strength: Real) -> Self {
        let (mut n, mut s1, mut s2, mut mx) = (0.0, 0.0, 0.0, 0.0 as Real);
        for v in norms {
            let e = (v - strength) / strength;
            n += 1.0;
            s1 += e;
            s2 += e * e;
            mx = mx.max(fabs(e));
        }
        let mean = s1 / n;
        Self {
            rms_pct: 100.0 * libm::Libm::<Real>::sqrt(s2 / n),
            std_pct: 100.0 * libm::Libm::<Real>::sqrt((s2 / n - mean * mean).max(0.0)),
            max_pct: 100.0 * mx,
        }
    }
}

/// Options of [`fit_ellipsoid`].
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct EllipsoidOptions {
    /// Reject outliers by the norm residual (default true).
    pub robust: bool,
    /// Outlier threshold: a sample is rejected when its distance to the ellipsoid (relative to
    /// the samples' RMS spread, about the radius) exceeds the median by more than
    /// `k_mad · max(1.4826 MAD, min_sigma)` (default 3.5, i.e. 3.5 σ for Gaussian noise).
    pub k_mad: Real,
    /// Floor of the robust σ (relative to the radius, default 0.002 = 0.2 %, about the noise of a
    /// good MEMS magnetometer), so that nearly noise-free data do not reject good samples for
    /// rounding.
    pub min_sigma: Real,
    /// Maximum number of reject-and-refit rounds (default 8).
    pub max_robust_iter: usize,
    /// Refine the algebraic fit by Levenberg-Marquardt on the norm residual (default true).
    pub refine: bool,
    /// Known field strength (uT), e.g. from the world magnetic model: scales `W` so that the
    /// calibrated field has this norm, which makes `S` physically meaningful. `None` (default):
    /// `det W = 1` (a volume-preserving correction) and `B` is the ellipsoid's geometric-mean
    /// radius. Ignored by the `Eye` model, whose `W` is `I` by definition.
    pub expected_strength: Option<Real>,
    /// Minimum spread ratio sqrt(λ_min/λ_max) of the raw sample covariance (default 0.02): a cheap
    /// test, before fitting, for samples on a plane or a line (a flat circle of samples with 0.3 %
    /// noise has about 0.005).
    pub min_spread: Real,
    /// Minimum coverage after the fit (default 0.1): the smallest principal standard deviation of
    /// the calibrated samples over the field strength, 0.577 for a full sphere. A scale-free
    /// spread ratio cannot tell a sphere from a noise blob (a stationary sensor) or a small cap of
    /// a huge sphere; this can. Every model needs the samples to explore the third dimension: in
    /// simulation (12000 samples, 0.125 uT noise, a 'sym' distortion, ±A° of pitch and roll while
    /// yawing, field 47.9 uT with 56° dip) the coverage is about 0.01 / 0.03 / 0.05 / 0.08 / 0.13
    /// / 0.18 for A = 2 / 5 / 10 / 15 / 25 / 40°, and the 'sym' fit's offset error 38 / 10 / 15 /
    /// 4.4 / 0.36 / 0.06 uT.
    pub min_coverage: Real,
    /// Maximum RMS of the calibrated field norm about the strength over the inliers (%, default
    /// 10; good calibrations leave 0.3-3 %).
    pub max_rms_pct: Real,
    /// Maximum condition number of the column-normalised algebraic design matrix (default 1e4).
    pub max_cond: Real,
    /// Maximum ratio of the largest to smallest principal axis of `W` (default 3; vehicle soft
    /// iron distorts by tens of percent, not by factors).
    pub max_axis_ratio: Real,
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

/// What every field calibration (ellipsoid, level, vector) gives: raw samples `m = S h + b`,
/// calibrated field `h = W (m − b)`, `|h| ≈ B`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct FieldCalibration {
    /// Hard-iron offset `b` (uT, sensor frame).
    pub offset: Vector3<Real>,
    /// Soft-iron matrix `S = W^-1`.
    pub soft_iron: Matrix3<Real>,
    /// Correction `W`.
    pub correction: Matrix3<Real>,
    /// Field strength `B` (uT).
    pub field_strength: Real,
    /// Raw norms `|m|` against `B`, over the inliers.
    pub before: NormStats,
    /// Calibrated norms `|W(m − b)|` against `B`, over the inliers.
    pub after: NormStats,
    /// Samples given.
    pub n_samples: usize,
    /// Samples kept by the outlier test.
    pub n_inliers: usize,
}

impl FieldCalibration {
    /// Calibrated field `W (m − b)` (uT).
    pub fn apply(&self, m: &Vector3<Real>) -> Vector3<Real> {
        self.correction * (m - self.offset)
    }

    /// The calibration `(S, b)` of the `inliers` of `n` samples against the strength `B`, with its
    /// norm figures; `None` when `S` is singular.
    pub(super) fn of<'a>(
        soft_iron: Matrix3<Real>,
        offset: Vector3<Real>,
        field_strength: Real,
        inliers: impl Iterator<Item = &'a Vector3<Real>> + Clone,
        n_samples: usize,
    ) -> Option<Self> {
        let correction = soft_iron.try_inverse()?;
        Some(Self {
            offset,
            soft_iron,
            correction,
            field_strength,
            before: NormStats::of(inliers.clone().map(|m| m.norm()), field_strength),
            after: NormStats::of(inliers.clone().map(|m| (correction * (m - offset)).norm()), field_strength),
            n_samples,
            n_inliers: inliers.count(),
        })
    }
}

/// Result of [`fit_ellipsoid`]: `S` and `W` symmetric positive definite (no arbitrary rotation).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct EllipsoidFit {
    pub model: EllipsoidModel,
    pub field: FieldCalibration,
    /// Spread ratio of the samples (see [`EllipsoidOptions::min_spread`]).
    pub spread_ratio: Real,
    /// Coverage of the calibrated samples (see [`EllipsoidOptions::min_coverage`]).
    pub coverage: Real,
    /// Normalised condition number of the algebraic fit's design matrix (see
    /// [`EllipsoidOptions::max_cond`]).
    pub cond: Real,
    /// Reject-and-refit rounds performed.
    pub robust_iterations: usize,
}

/// Spread ratio sqrt(λ_min/λ_max) of the covariance of the samples (0 for fewer than 2).
pub fn spread_ratio(samples: &[[Real; 3]]) -> Real {
    let pts: Vec<Vector3<Real>> = samples.iter().map(|s| Vector3::from(*s)).collect();
    spread_of(&pts, &alloc::vec![true; pts.len()])
}

fn spread_of(pts: &[Vector3<Real>], mask: &[bool]) -> Real {
    let ev = covariance_eigenvalues(masked(pts, mask));
    let (lmin, lmax) = (ev.min().max(0.0), ev.max());
    if lmax > 0.0 {
        libm::Libm::<Real>::sqrt(lmin / lmax)
    } else {
        0.0
    }
}

/// Smallest eigenvalue of the covariance of the points (≥ 0).
fn min_variance(pts: &[Vector3<Real>]) -> Real {
    covariance_eigenvalues(pts.iter()).min().max(0.0)
}

/// Eigenvalues of the covariance of the points (zeros for fewer than two).
pub(super) fn covariance_eigenvalues<'a>(pts: impl Iterator<Item = &'a Vector3<Real>> + Clone) -> Vector3<Real> {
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
        .sum::<Matrix3<Real>>()
        / n;
    SymmetricEigen::new(cov).eigenvalues
}

fn masked<'a>(
    pts: &'a [Vector3<Real>],
    mask: &'a [bool],
) -> impl Iterator<Item = &'a Vector3<Real>> + Clone {
    pts.iter().zip(mask).filter(|(_, &k)| k).map(|(p, _)| p)
}

fn masked_mean(pts: &[Vector3<Real>], mask: &[bool]) -> (Real, Vector3<Real>) {
    let n = mask.iter().filter(|&&k| k).count() as Real;
    (n, masked(pts, mask).sum::<Vector3<Real>>() / n.max(1.0))
}

/// Gross-outlier screen before the first fit, whose least squares a single spike can ruin: on an
/// ellipsoid with axis ratio at most `R` every sample lies within `R` times the median distance
/// of the centre; the coordinate-wise median stands in for the unknown centre, and the factor
/// `2R` leaves room for its bias under partial coverage.
fn screen_gross(pts: &[Vector3<Real>], max_axis_ratio: Real) -> Vec<bool> {
    let centre = Vector3::from_fn(|i, _| median(&pts.iter().map(|p| p[i]).collect::<Vec<Real>>()));
    let distance: Vec<Real> = pts.iter().map(|p| (p - centre).norm()).collect();
    let limit = 2.0 * max_axis_ratio * median(&distance);
    distance.iter().map(|&d| d <= limit).collect()
}

/// Parameter maps of the three models onto the full symmetric parametrisation.
///
/// Algebraic fit, in normalised coordinates `p`: the quadric `pᵀ(I + Δ)p + gᵀp + c = 0`
/// with `trace Δ = 0` (the trace fixes the quadric's scale and excludes no ellipsoid), unknowns
/// `[d1, d2, d3, d4, d5, g1, g2, g3, c]`, `Δ = [[d1, d3, d4], [d3, d2, d5], [d4, d5, −d1−d2]]`.
/// Refinement: `[u11, u22, u33, u12, u13, u23, b1, b2, b3]` of the symmetric `U` and centre `b`.
/// Each model's parameters are `T ·` the full ones.
fn alg_map<const P: usize>(model: EllipsoidModel) -> SMatrix<Real, P, 9> {
    let keep: &[usize] = match model {
        EllipsoidModel::Eye => &[5, 6, 7, 8],
        EllipsoidModel::Diag => &[0, 1, 5, 6, 7, 8],
        EllipsoidModel::Sym => &[0, 1, 2, 3, 4, 5, 6, 7, 8],
    };
    SMatrix::from_fn(|i, j| if keep[i] == j { 1.0 } else { 0.0 })
}

fn lm_map<const P: usize>(model: EllipsoidModel) -> SMatrix<Real, P, 9> {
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

pub(super) fn unpack(theta9: &SVector<Real, 9>) -> (Matrix3<Real>, Vector3<Real>) {
    let t = theta9;
    let u = Matrix3::new(t[0], t[3], t[4], t[3], t[1], t[5], t[4], t[5], t[2]);
    (u, Vector3::new(t[6], t[7], t[8]))
}

pub(super) fn pack(u: &Matrix3<Real>, b: &Vector3<Real>) -> SVector<Real, 9> {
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
fn map_pinv<const P: usize>(t: &SMatrix<Real, P, 9>, theta9: &SVector<Real, 9>) -> SVector<Real, P> {
    SVector::from_fn(|i, _| t.row(i).transpose().dot(theta9) / t.row(i).norm_squared())
}

/// Symmetric square root of a symmetric positive-definite matrix, or the reason it is not one.
fn sqrtm_spd(m: &Matrix3<Real>, max_axis_ratio: Real) -> Result<Matrix3<Real>, CalError> {
    let eig = SymmetricEigen::new(*m);
    let (lmin, lmax) = (eig.eigenvalues.min(), eig.eigenvalues.max());
    if !(lmin > 0.0) || !lmax.is_finite() {
        return Err(CalError::NotPositiveDefinite);
    }
    let axis_ratio = libm::Libm::<Real>::sqrt(lmax / lmin);
    if !(axis_ratio <= max_axis_ratio) {
        return Err(CalError::ImplausibleSoftIron { axis_ratio });
    }
    let d = Matrix3::from_diagonal(&eig.eigenvalues.map(libm::Libm::<Real>::sqrt));
    let s = eig.eigenvectors * d * eig.eigenvectors.transpose();
    Ok((s + s.transpose()) * 0.5)
}

/// Algebraic quadric fit on the masked normalised points; returns `U, b` with
/// `|U (p − b)| = 1` on the fitted ellipsoid, and the design's normalised condition number.
fn algebraic_fit<const P: usize>(
    model: EllipsoidModel,
    pts: &[Vector3<Real>],
    mask: &[bool],
    opts: &EllipsoidOptions,
) -> Result<(Matrix3<Real>, Vector3<Real>, Real), CalError> {
    let t = alg_map::<P>(model);
    let mut info = SqrtInfo::<P>::new();
    for p in masked(pts, mask) {
        let (x, y, z) = (p[0], p[1], p[2]);
        let row9 = SVector::<Real, 9>::from([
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
fn sym_bilinear(x: &Vector3<Real>, y: &Vector3<Real>) -> [Real; 6] {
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
pub(super) fn distance_row(u: &Matrix3<Real>, b: &Vector3<Real>, p: &Vector3<Real>) -> Option<(Real, SVector<Real, 9>)> {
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
    let row = SVector::<Real, 9>::from_fn(|k, _| {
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
fn cost(u: &Matrix3<Real>, b: &Vector3<Real>, pts: &[Vector3<Real>], mask: &[bool], huber: Option<Real>) -> Real {
    if Cholesky::new(*u).is_none() {
        return Real::INFINITY;
    }
    let mut sum = 0.0;
    for p in masked(pts, mask) {
        let Some((d, _)) = distance_row(u, b, p) else {
            return Real::INFINITY;
        };
        let d = fabs(d);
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
    pts: &[Vector3<Real>],
    mask: &[bool],
    (u0, b0): (Matrix3<Real>, Vector3<Real>),
    huber: Option<Real>,
    max_iter: usize,
) -> (Matrix3<Real>, Vector3<Real>) {
    let t = lm_map::<P>(model);
    let mut theta = map_pinv(&t, &pack(&u0, &b0));
    let (mut u, mut b) = unpack(&(t.transpose() * theta));
    let mut c = cost(&u, &b, pts, mask, huber);
    let mut mu = 1e-3;
    for _ in 0..max_iter {
        if !c.is_finite() {
            break;
        }
        let mut jtj = SMatrix::<Real, P, P>::zeros();
        let mut jtr = SVector::<Real, P>::zeros();
        for p in masked(pts, mask) {
            let Some((d, row9)) = distance_row(&u, &b, p) else {
                continue;
            };
            let h = match huber {
                Some(hc) if fabs(d) > hc => hc / fabs(d),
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
                let gain = (c - cc) / c.max(Real::MIN_POSITIVE);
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

/// Coverage of the masked points calibrated by `(u, b)` (see [`EllipsoidOptions::min_coverage`]):
/// the smallest principal standard deviation of `U(p − b)`, whose norm is 1 on the ellipsoid.
fn coverage_of(u: &Matrix3<Real>, b: &Vector3<Real>, pts: &[Vector3<Real>], mask: &[bool]) -> Real {
    let calibrated: Vec<Vector3<Real>> = masked(pts, mask).map(|p| u * (p - b)).collect();
    libm::Libm::<Real>::sqrt(min_variance(&calibrated))
}

/// Absolute distances of all points to the ellipsoid ([`distance_row`]; ∞ at the centre).
fn distances(u: &Matrix3<Real>, b: &Vector3<Real>, pts: &[Vector3<Real>]) -> Vec<Real> {
    pts.iter().map(|p| distance_row(u, b, p).map_or(Real::INFINITY, |(d, _)| fabs(d))).collect()
}

/// Largest fraction of outliers of the robust ellipsoid fit: its trimmed start keeps the nearest
/// 60 % of the samples, so that up to 40 % disturbed samples leave it on undisturbed ones.
const MAX_OUTLIER_FRACTION: Real = 0.4;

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
/// 4. Robust mode ([`robust_fit`], on the distance to the ellipsoid): from two starts, all
///    samples and the nearest 60 % (a disturbance held through a long steady stretch, an
///    aircraft's switched load in a turn, is partly absorbed by a fit of all samples, and its
///    distances no longer stand out), reject samples farther than the median by `k_mad` robust σ
///    (MAD, at least `min_sigma`) and refit from the previous solution, until the inlier set is
///    stable or `max_robust_iter` rounds; the start with the smaller median distance wins, and
///    more than 40 % outliers are refused.
/// 5. Scale: `B = expected_strength` if given, else `det W = 1`; `Eye` has `W = I`, `B` the
///    radius.
/// 6. Acceptance: refused unless the calibrated samples explore all three dimensions of the
///    sphere (`min_coverage`, which also rejects huge spheres fitted to a small cap) and lie on
///    it (`max_rms_pct`, which rejects small spheres fitted to a noise blob).
pub fn fit_ellipsoid(
    samples: &[[Real; 3]],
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
    let raw: Vec<Vector3<Real>> = samples.iter().map(|s| Vector3::from(*s)).collect();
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
    let scale = libm::Libm::<Real>::sqrt(
        masked(&raw, &mask)
            .map(|m| (m - mean).norm_squared())
            .sum::<Real>()
            / kept as Real,
    );
    let pts: Vec<Vector3<Real>> = raw.iter().map(|m| (m - mean) / scale).collect();

    let fit = |mask: &[bool], start: Option<(Matrix3<Real>, Vector3<Real>)>| match model {
        EllipsoidModel::Eye => fit_once::<4>(model, &pts, mask, opts, start),
        EllipsoidModel::Diag => fit_once::<6>(model, &pts, mask, opts, start),
        EllipsoidModel::Sym => fit_once::<9>(model, &pts, mask, opts, start),
    };
    let (u1, b1, first_cond) = fit(&mask, None)?;
    let cond = first_cond.unwrap_or(Real::NAN);
    let (u, b, mask, rounds) = if opts.robust {
        // The screened samples; the fit of all of them is the one above.
        let index: Vec<usize> = (0..n).filter(|&i| mask[i]).collect();
        let sub: Vec<Vector3<Real>> = index.iter().map(|&i| pts[i]).collect();
        let solve = |keep: &[bool], near: Option<&(Matrix3<Real>, Vector3<Real>)>| match near {
            None if keep.iter().all(|&k| k) => Ok((u1, b1)),
            _ => {
                let (u, b, _) = match model {
                    EllipsoidModel::Eye => fit_once::<4>(model, &sub, keep, opts, near.copied()),
                    EllipsoidModel::Diag => fit_once::<6>(model, &sub, keep, opts, near.copied()),
                    EllipsoidModel::Sym => fit_once::<9>(model, &sub, keep, opts, near.copied()),
                }?;
                Ok((u, b))
            }
        };
        let robust = RobustOptions {
            k_mad: opts.k_mad,
            min_sigma: opts.min_sigma,
            max_iter: opts.max_robust_iter,
            max_outlier_fraction: MAX_OUTLIER_FRACTION,
            min_inliers: model.min_samples(),
        };
        let ((u, b), keep, rounds) = robust_fit(solve, |(u, b): &(Matrix3<Real>, Vector3<Real>)| distances(u, b, &sub), sub.len(), &robust)?;
        let mut full = alloc::vec![false; n];
        index.iter().zip(&keep).for_each(|(&i, &k)| full[i] = k);
        (u, b, full, rounds)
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
                .unwrap_or_else(|| libm::Libm::<Real>::cbrt(1.0 / u_m.determinant()));
            (u_m * strength, strength)
        }
    };
    let soft_iron = Cholesky::new(correction)
        .ok_or(CalError::NotPositiveDefinite)?
        .inverse();
    let soft_iron = (soft_iron + soft_iron.transpose()) * 0.5;
    let inliers = || masked(&raw, &mask);
    let calibrated: Vec<Vector3<Real>> = inliers().map(|m| correction * (m - offset)).collect();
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
        field: FieldCalibration {
            offset,
            soft_iron,
            correction,
            field_strength: strength,
            before,
            after,
            n_samples: n,
            n_inliers: mask.iter().filter(|&&k| k).count(),
        },
        spread_ratio: spread,
        coverage,
        cond,
        robust_iterations: rounds,
    })
}

/// `U`, `b` in normalised coordinates and, when the algebraic fit ran, its condition number.
type FitOnce = Result<(Matrix3<Real>, Vector3<Real>, Option<Real>), CalError>;

/// One fit on the masked points: algebraic (or warm start), then the optional refinement; the
/// refined `U` is checked again so refinement cannot produce an implausible correction.
///
/// Without a warm start the refinement is robust (Huber, threshold `k_mad · min_sigma` of the
/// radius) when `opts.robust`, and when the algebraic fit of a soft-iron model fails (a band of
/// attitudes with disturbed samples makes its quadric implausible) it starts from the sphere fit
/// instead: the distance refinement, unlike the algebraic fit, recovers the ellipsoid from there.
fn fit_once<const P: usize>(
    model: EllipsoidModel,
    pts: &[Vector3<Real>],
    mask: &[bool],
    opts: &EllipsoidOptions,
    start: Option<(Matrix3<Real>, Vector3<Real>)>,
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
        None if opts.robust => Some(opts.k_mad * opts.min_sigma * libm::Libm::<Real>::cbrt(1.0 / u0.determinant())),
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
pub fn choose_model(samples: &[[Real; 3]]) -> EllipsoidModel {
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
    samples: &[[Real; 3]],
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
