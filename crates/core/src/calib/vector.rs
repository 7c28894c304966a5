//! Attitude-aided vector calibration `m = S (C_n^b m_n) + b`: raw field samples against the field a
//! known attitude predicts in the sensor frame, by robust linear least squares.

use crate::math::real::Real;
use alloc::vec::Vec;
use nalgebra::{Matrix3, SMatrix, SVector, Vector3};

use super::ellipsoid::{covariance_eigenvalues, FieldCalibration};
use super::lsq::{cond_of, SqrtInfo};
use super::robust::{median, robust_fit, RobustOptions};
use super::CalError;

/// Model of [`fit_vector`].
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum VectorModel {
    /// `S` any 3×3 matrix (9 unknowns, row-major) and `b` (3): needs some tilt.
    General,
    /// `S` symmetric with `S_zz` fixed to 1, unknowns `[S_xx, S_xy, S_xz, S_yy, S_yz, b_x, b_y,
    /// b_z]`: a vehicle that hardly tilts sees an almost constant vertical field `m_D`, so `b_z`
    /// and `S_zz` enter only as `b_z + S_zz m_D` and only that combination is determined; this
    /// model reports it as `b_z` (the effective vertical offset `b_z + (S_zz − 1) m_D`), which is
    /// what the heading needs, instead of splitting it with a tilt the attitude is not accurate
    /// enough to give.
    Level,
}

impl VectorModel {
    /// `"general"` or `"level"`.
    pub fn name(self) -> &'static str {
        match self {
            VectorModel::General => "general",
            VectorModel::Level => "level",
        }
    }

    /// Row of the design matrix for `axis` of a sample whose expected field is `p`, padded to 12,
    /// and the part of the measurement fixed by the model (`S_zz p_z` of the level model).
    fn row(self, p: &Vector3<Real>, axis: usize) -> ([Real; 12], Real) {
        let mut a = [0.0; 12];
        match self {
            VectorModel::General => {
                a[3 * axis..3 * axis + 3].copy_from_slice(p.as_slice());
                a[9 + axis] = 1.0;
                (a, 0.0)
            }
            VectorModel::Level => {
                // S = [[x0, x1, x2], [x1, x3, x4], [x2, x4, 1]], b = x5..x7.
                let cols: [usize; 3] = [[0, 1, 2], [1, 3, 4], [2, 4, usize::MAX]][axis];
                for (c, v) in cols.iter().zip(p.iter()) {
                    if *c != usize::MAX {
                        a[*c] = *v;
                    }
                }
                a[5 + axis] = 1.0;
                (a, if axis == 2 { p[2] } else { 0.0 })
            }
        }
    }

    /// `(S, b)` of the unknowns `x`.
    fn unpack(self, x: &[Real]) -> (Matrix3<Real>, Vector3<Real>) {
        match self {
            VectorModel::General => (
                Matrix3::from_row_slice(&x[..9]),
                Vector3::new(x[9], x[10], x[11]),
            ),
            VectorModel::Level => level_unpack(x),
        }
    }

    /// Indices of `b` among the unknowns, and the weight of each `S` unknown in the Frobenius
    /// norm of `S` (a symmetric off-diagonal unknown stands for two entries).
    fn parts(self) -> ([usize; 3], &'static [(usize, Real)]) {
        match self {
            VectorModel::General => (
                [9, 10, 11],
                &[(0, 1.0), (1, 1.0), (2, 1.0), (3, 1.0), (4, 1.0), (5, 1.0), (6, 1.0), (7, 1.0), (8, 1.0)],
            ),
            VectorModel::Level => ([5, 6, 7], &[(0, 1.0), (1, 2.0), (2, 2.0), (3, 1.0), (4, 2.0)]),
        }
    }
}

impl core::str::FromStr for VectorModel {
    type Err = CalError;

    fn from_str(s: &str) -> Result<Self, CalError> {
        match s {
            "general" => Ok(VectorModel::General),
            "level" => Ok(VectorModel::Level),
            _ => Err(CalError::InvalidParameter("vector model must be one of general, level")),
        }
    }
}

/// `(S, b)` of the level parametrisation `x = [S_xx, S_xy, S_xz, S_yy, S_yz, b_x, b_y, b_z]`:
/// `S` symmetric with `S_zz = 1`, `b_z` the effective vertical offset.
pub fn level_unpack(x: &[Real]) -> (Matrix3<Real>, Vector3<Real>) {
    (
        Matrix3::new(x[0], x[1], x[2], x[1], x[3], x[4], x[2], x[4], 1.0),
        Vector3::new(x[5], x[6], x[7]),
    )
}

/// Options of [`fit_vector`].
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct VectorOptions {
    pub model: VectorModel,
    /// Outlier test and refusal of the robust fit (default `k_mad` 5, 10 rounds, at most 40 %
    /// outliers, at least 12 inliers).
    pub robust: RobustOptions,
    /// The expected field must spread over two directions: principal standard deviation at least
    /// this fraction of its strength (default 0.2: the vehicle turned).
    pub min_spread: Real,
    /// General model: the third principal spread of the expected field at least this (uT,
    /// default 0.1: some tilt).
    pub min_vertical_spread: Real,
    /// Largest predicted 1-σ of `|b|` (uT, default 0.5).
    pub max_sigma_offset: Real,
    /// Largest condition number of `S` (default 3; a reflection is refused too).
    pub max_axis_ratio: Real,
}

impl Default for VectorOptions {
    fn default() -> Self {
        Self {
            model: VectorModel::General,
            robust: RobustOptions { k_mad: 5.0, min_sigma: 1e-9, max_iter: 10, max_outlier_fraction: 0.4, min_inliers: 12 },
            min_spread: 0.2,
            min_vertical_spread: 0.1,
            max_sigma_offset: 0.5,
            max_axis_ratio: 3.0,
        }
    }
}

/// Result of [`fit_vector`]: `m = S p + b` for the expected field `p`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct VectorFit {
    pub model: VectorModel,
    /// `S` general (not necessarily symmetric: it also absorbs a mounting rotation); the strength
    /// is the median norm of the expected field.
    pub field: FieldCalibration,
    /// Principal standard deviations of the expected field, largest first (uT).
    pub spread: [Real; 3],
    /// Condition number of the column-normalised regression matrix (all samples).
    pub cond: Real,
    /// Predicted 1-σ of `|b|` (uT) and of the Frobenius norm of `S`, from the residual
    /// (white-noise assumption, so optimistic for correlated errors).
    pub sigma_offset: Real,
    pub sigma_soft_iron: Real,
    /// RMS vector residual of the inliers (uT).
    pub residual_rms: Real,
}

/// Principal standard deviations of the points, largest first.
pub(super) fn principal_spreads(pts: &[Vector3<Real>]) -> [Real; 3] {
    let ev = covariance_eigenvalues(pts.iter());
    let mut s = [ev[0], ev[1], ev[2]].map(|v| libm::Libm::<Real>::sqrt(v.max(0.0)));
    s.sort_by(|a, b| b.total_cmp(a));
    s
}

/// Attitude-aided calibration from raw field samples `m` (uT) and the field expected at the same
/// instants in the sensor frame, `expected = C_n^b m_n` (uT).
///
/// Solves `m = S expected + b` by linear least squares (QR), robustly ([`robust_fit`]: passing
/// disturbances, a switched load). Refuses unless the expected field spreads over at least two
/// directions (the vehicle turned), for the general model also over the third (some tilt), the
/// predicted 1-σ of the offset is at most `max_sigma_offset` and `S` is a plausible distortion
/// (no reflection, condition number at most `max_axis_ratio`); also non-finite input, fewer than
/// 12 samples and too many outliers.
pub fn fit_vector(m: &[[Real; 3]], expected: &[[Real; 3]], opts: &VectorOptions) -> Result<VectorFit, CalError> {
    match opts.model {
        VectorModel::General => fit_vector_p::<12>(m, expected, opts),
        VectorModel::Level => fit_vector_p::<8>(m, expected, opts),
    }
}

fn fit_vector_p<const P: usize>(
    m: &[[Real; 3]],
    expected: &[[Real; 3]],
    opts: &VectorOptions,
) -> Result<VectorFit, CalError> {
    let n = m.len();
    if expected.len() != n {
        return Err(CalError::LengthMismatch { expected: n, got: expected.len() });
    }
    if n < 12 {
        return Err(CalError::TooFewSamples { needed: 12, got: n });
    }
    let finite = |s: &[Real; 3]| s.iter().all(|v| v.is_finite());
    if let Some(index) = (0..n).position(|i| !(finite(&m[i]) && finite(&expected[i]))) {
        return Err(CalError::NonFinite { index });
    }
    let model = opts.model;
    let meas: Vec<Vector3<Real>> = m.iter().map(|s| Vector3::from(*s)).collect();
    let p: Vec<Vector3<Real>> = expected.iter().map(|s| Vector3::from(*s)).collect();
    // Rows and right-hand sides of the three axes of every sample.
    let rows: Vec<[(SVector<Real, P>, Real); 3]> = (0..n)
        .map(|i| {
            core::array::from_fn(|axis| {
                let (a, fixed) = model.row(&p[i], axis);
                (SVector::<Real, P>::from_fn(|j, _| a[j]), meas[i][axis] - fixed)
            })
        })
        .collect();
    let info = |keep: &[bool]| {
        let mut info = SqrtInfo::<P>::new();
        for (r, _) in rows.iter().zip(keep).filter(|(_, &k)| k) {
            for (a, y) in r {
                info.add(a, *y);
            }
        }
        info
    };
    let norms: Vec<Real> = p.iter().map(|v| v.norm()).collect();
    let strength = median(&norms);
    let spread = principal_spreads(&p);
    let cond = info(&alloc::vec![true; n]).cond_normalised();
    if !(spread[1] >= opts.min_spread * strength) {
        return Err(CalError::ExpectedFieldSpread { direction: 2, spread: spread[1], needed: opts.min_spread * strength });
    }
    if model == VectorModel::General && !(spread[2] >= opts.min_vertical_spread) {
        return Err(CalError::ExpectedFieldSpread { direction: 3, spread: spread[2], needed: opts.min_vertical_spread });
    }
    let residual = |x: &SVector<Real, P>| -> Vec<Real> {
        rows.iter()
            .map(|r| libm::Libm::<Real>::sqrt(r.iter().map(|(a, y)| (y - a.dot(x)) * (y - a.dot(x))).sum::<Real>()))
            .collect()
    };
    let solve = |keep: &[bool], _: Option<&SVector<Real, P>>| info(keep).solve(0.0).ok_or(CalError::IllConditioned { cond });
    let (x, keep, _) = robust_fit(solve, residual, n, &opts.robust)?;
    let n_in = keep.iter().filter(|&&k| k).count();
    let rss: Real = residual(&x).iter().zip(&keep).filter(|(_, &k)| k).map(|(r, _)| r * r).sum();
    // Covariance of the unknowns per unit variance: (R^T R)^-1 = R^-1 R^-T.
    let var = rss / (3 * n_in).saturating_sub(P).max(1) as Real;
    let r_inv = info(&keep)
        .r
        .solve_upper_triangular(&SMatrix::<Real, P, P>::identity())
        .ok_or(CalError::IllConditioned { cond })?;
    let cov_diag = |i: usize| r_inv.row(i).norm_squared();
    let (b_idx, s_weights) = model.parts();
    let sigma_offset = libm::Libm::<Real>::sqrt(var * b_idx.iter().map(|&i| cov_diag(i)).sum::<Real>());
    let sigma_soft_iron = libm::Libm::<Real>::sqrt(var * s_weights.iter().map(|&(i, w)| w * cov_diag(i)).sum::<Real>());
    if !(sigma_offset <= opts.max_sigma_offset) {
        return Err(CalError::UndeterminedOffset { sigma: sigma_offset, limit: opts.max_sigma_offset, cond });
    }
    let (soft_iron, offset) = model.unpack(x.as_slice());
    let (det, s_cond) = (soft_iron.determinant(), cond_of(&soft_iron));
    let inliers = meas.iter().zip(&keep).filter(|(_, &k)| k).map(|(v, _)| v);
    let field = match FieldCalibration::of(soft_iron, offset, strength, inliers, n) {
        Some(field) if det > 0.0 && s_cond <= opts.max_axis_ratio => field,
        _ => return Err(CalError::ImplausibleSoftIronMatrix { cond: s_cond, det }),
    };
    Ok(VectorFit {
        model,
        field,
        spread,
        cond,
        sigma_offset,
        sigma_soft_iron,
        residual_rms: libm::Libm::<Real>::sqrt(rss / n_in as Real),
    })
}
