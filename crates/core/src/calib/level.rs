//! Attitude-independent hard/soft-iron calibration of a vehicle that hardly tilts (a car), against
//! the Earth field's horizontal and vertical strengths `H` and `D`: a level sensor at magnetic
//! heading ψ measures `m = S [H cos ψ, −H sin ψ, D] + b`.

use crate::math::real::Real;
use alloc::vec::Vec;
use nalgebra::{Matrix2, SMatrix, SVector, SymmetricEigen, Vector2, Vector3};

use super::ellipsoid::FieldCalibration;
use super::harmonic::heading_coverage;
use super::lsq::{cond_of, SqrtInfo};
use super::robust::{check_outliers, mad_reject, quantile, robust_fit, RobustOptions};
use super::vector::{level_unpack, principal_spreads};
use super::CalError;
use crate::math::fmath::{asin, atan2, fabs, hypot};

/// Options of [`fit_ellipsoid_level`].
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct LevelOptions {
    /// Refine the closed form by Gauss-Newton on the field-norm residual (default true).
    pub refine: bool,
    /// Weight of the vertical residual against the field-norm one in the refinement (default 1).
    pub vertical_weight: Real,
    /// Outlier test and refusal (default `k_mad` 5, 10 rounds, at most 40 % outliers, 12 inliers).
    pub robust: RobustOptions,
    /// The horizontal field must turn: minor principal standard deviation of `m_xy` at least this
    /// fraction of `H` (default 0.2).
    pub min_spread: Real,
    /// Calibrated headings must occupy this many of the 12 sectors (default 8) ...
    pub min_sectors: usize,
    /// ... leave no empty arc above this (deg, default 90) ...
    pub max_gap_deg: Real,
    /// ... a sector counting with this many samples (default 3).
    pub min_sector_weight: Real,
    /// Largest condition number of `S` (default 3; a reflection is refused too).
    pub max_axis_ratio: Real,
    /// Largest RMS scatter of the calibrated norm over the inliers (% of the strength, default 10).
    pub max_rms_pct: Real,
    /// Largest tilt (deg, default 10) estimated from the vertical residual (see [`LevelFit::tilt_p90_deg`]).
    pub max_tilt_deg: Real,
}

impl Default for LevelOptions {
    fn default() -> Self {
        Self {
            refine: true,
            vertical_weight: 1.0,
            robust: RobustOptions { k_mad: 5.0, min_sigma: 1e-9, max_iter: 10, max_outlier_fraction: 0.4, min_inliers: 12 },
            min_spread: 0.2,
            min_sectors: 8,
            max_gap_deg: 90.0,
            min_sector_weight: 3.0,
            max_axis_ratio: 3.0,
            max_rms_pct: 10.0,
            max_tilt_deg: 10.0,
        }
    }
}

/// Result of [`fit_ellipsoid_level`]: `h = W (m − b)`, `W = S^-1`, `S` symmetric with `S_zz = 1`
/// and `b_z` the effective vertical offset `b_z + (S_zz − 1) D`, the only combination of the two a
/// level vehicle determines (and exactly what the heading needs).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct LevelFit {
    /// The strength is `sqrt(H² + D²)`.
    pub field: FieldCalibration,
    /// `H` and `D` (uT).
    pub horizontal: Real,
    pub down: Real,
    /// Occupied sectors and largest empty arc (deg) of the calibrated headings.
    pub sectors: usize,
    pub max_gap_deg: Real,
    /// Principal standard deviations of the raw `m_xy` over `H`.
    pub spread_major: Real,
    pub spread_minor: Real,
    /// About the vehicle's tilt (deg): `asin(|h_z − D| / H)` at the 90th percentile over the
    /// samples whose field norm is as good as the inliers' (`h_z − D` is about `H sin(tilt)
    /// cos(heading)`).
    pub tilt_p90_deg: Real,
    /// Whether the Gauss-Newton refinement ran (else the closed form).
    pub refined: bool,
    /// RMS of the field-norm residual `|h| − sqrt(H² + D²)` of the inliers (uT).
    pub residual_rms: Real,
}

type Params = SVector<Real, 8>;

/// Calibrated field `W (m − b)` of the level parametrisation `x` at every sample, or `None` for
/// a singular `S`.
fn apply(pts: &[Vector3<Real>], x: &Params) -> Option<Vec<Vector3<Real>>> {
    let (s, b) = level_unpack(x.as_slice());
    let w = s.try_inverse()?;
    Some(pts.iter().map(|p| w * (p - b)).collect())
}

/// Closed-form level parametrisation of the kept samples:
///
/// 1. `m_xy` traces the ellipse `(m_xy − c)ᵀ Q (m_xy − c) = 1` with `c = b_xy + S_xy,z D` and
///    `Q = (H S_2x2)^-2`: an algebraic conic fit (trace normalised, on centred and scaled
///    samples), then `S_2x2 = Q^-1/2 / H`, the symmetric square root (`S` symmetric fixes the
///    rotation an ellipse leaves free);
/// 2. `m_z = c_z + p · (m_xy − c)` with `p = S_2x2^-1 [S_zx, S_zy]`: a plane fit;
/// 3. `b_xy = c − [S_xz, S_yz] D`, `S_zz = 1` and the effective `b_z = c_z − D`.
fn closed_form(pts: &[Vector3<Real>], keep: &[bool], h: Real, d: Real) -> Result<Params, CalError> {
    let kept: Vec<&Vector3<Real>> = pts.iter().zip(keep).filter(|(_, &k)| k).map(|(p, _)| p).collect();
    let nk = kept.len().max(1) as Real;
    let c0 = kept.iter().fold(Vector2::zeros(), |s, p| s + p.xy()) / nk;
    let s0 = libm::Libm::<Real>::sqrt(kept.iter().map(|p| (p.xy() - c0).norm_squared()).sum::<Real>() / nk);
    // a u² + b uv + (1 − a) v² + e u + f v + g = 0
    let mut conic_ls = SqrtInfo::<5>::new();
    for p in &kept {
        let uv = (p.xy() - c0) / s0;
        let (u, v) = (uv[0], uv[1]);
        conic_ls.add(&SVector::<Real, 5>::new(u * u - v * v, u * v, u, v, 1.0), -v * v);
    }
    let not_an_ellipse = CalError::NotAnEllipse;
    let k5 = conic_ls.solve(0.0).ok_or(not_an_ellipse)?;
    let (a, bb, e, f, g) = (k5[0], k5[1], k5[2], k5[3], k5[4]);
    let conic = Matrix2::new(a, bb / 2.0, bb / 2.0, 1.0 - a);
    let centre = conic.try_inverse().ok_or(not_an_ellipse)? * Vector2::new(-0.5 * e, -0.5 * f);
    let k = centre.dot(&(conic * centre)) - g;
    if !(k > 0.0) {
        return Err(not_an_ellipse);
    }
    let eig = SymmetricEigen::new(conic / k);
    if !eig.eigenvalues.iter().all(|&l| l > 0.0) {
        return Err(not_an_ellipse);
    }
    // Q = conic / (k s0²) in uT; Q^-1/2 = s0 (conic / k)^-1/2.
    let inv_sqrt = Matrix2::from_diagonal(&eig.eigenvalues.map(|l| 1.0 / libm::Libm::<Real>::sqrt(l)));
    let s2 = eig.eigenvectors * inv_sqrt * eig.eigenvectors.transpose() * (s0 / h);
    let c = c0 + centre * s0;
    let mut plane_ls = SqrtInfo::<3>::new();
    for p in &kept {
        let r = p.xy() - c;
        plane_ls.add(&SVector::<Real, 3>::new(1.0, r[0], r[1]), p[2]);
    }
    let plane = plane_ls.solve(0.0).ok_or(not_an_ellipse)?;
    let s_zxy = s2 * Vector2::new(plane[1], plane[2]);
    let b_xy = c - s_zxy * d;
    Ok(Params::from_column_slice(&[
        s2[(0, 0)],
        s2[(0, 1)],
        s_zxy[0],
        s2[(1, 1)],
        s_zxy[1],
        b_xy[0],
        b_xy[1],
        plane[0] - d,
    ]))
}

/// Field-norm residual `|W (m − b)| − F` (F = sqrt(H² + D²); independent of the attitude) and
/// vertical residual `(W (m − b))_z − D` (zero only at level) of every sample.
fn residuals(pts: &[Vector3<Real>], x: &Params, h: Real, d: Real) -> Option<(Vec<Real>, Vec<Real>)> {
    let f = hypot(h, d);
    let cal = apply(pts, x)?;
    Some((cal.iter().map(|c| c.norm() - f).collect(), cal.iter().map(|c| c[2] - d).collect()))
}

/// Gauss-Newton on the norm residual and the vertical one weighted by `vertical_weight`, over the
/// kept samples, from `x0`. The norm residual holds for tilted samples too (the tilt moves a
/// sample along the ellipsoid), but on level data it leaves three directions free (every
/// ellipsoid through the level ellipse fits it): the weak vertical residual fixes them.
///
/// With `W = S^-1` and `c = W (m − b)`: `dc = −W (dS c + db)`, so `d|c| = −(Wᵀ c)ᵀ (dS c + db) /
/// |c|` and `dc_z = −W_z (dS c + db)`, `dS` one of the symmetric unit perturbations.
pub fn level_gauss_newton(
    pts: &[Vector3<Real>],
    keep: &[bool],
    x0: &Params,
    h: Real,
    d: Real,
    vertical_weight: Real,
) -> Result<Params, CalError> {
    const MAX_ITER: usize = 20;
    let f = hypot(h, d);
    // −gᵀ dS c for dS = E_xx, E_xy + E_yx, E_xz + E_zx, E_yy, E_yz + E_zy, then −gᵀ db.
    let along = |g: &Vector3<Real>, c: &Vector3<Real>| {
        -Params::from_column_slice(&[
            g[0] * c[0],
            g[0] * c[1] + g[1] * c[0],
            g[0] * c[2] + g[2] * c[0],
            g[1] * c[1],
            g[1] * c[2] + g[2] * c[1],
            g[0],
            g[1],
            g[2],
        ])
    };
    let mut x = *x0;
    for _ in 0..MAX_ITER {
        let (s, b) = level_unpack(x.as_slice());
        let w = s.try_inverse().ok_or(CalError::NotPositiveDefinite)?;
        let wz = w.row(2).transpose();
        let mut jtj = SMatrix::<Real, 8, 8>::zeros();
        let mut jtr = Params::zeros();
        for p in pts.iter().zip(keep).filter(|(_, &k)| k).map(|(p, _)| p) {
            let c = w * (p - b);
            let norm = c.norm();
            let j_n = along(&(w.transpose() * c), &c) / norm;
            let j_z = along(&wz, &c) * vertical_weight;
            let (r_n, r_z) = (norm - f, vertical_weight * (c[2] - d));
            jtj += j_n * j_n.transpose() + j_z * j_z.transpose();
            jtr += j_n * r_n + j_z * r_z;
        }
        let step = jtj.lu().solve(&-jtr).ok_or(CalError::NotPositiveDefinite)?;
        x += step;
        if step.norm() < 1e-10 * (1.0 + x.norm()) {
            break;
        }
    }
    Ok(x)
}

/// Level ellipsoid calibration of raw field samples `m` (uT, sensor frame FRD) against the Earth
/// field's horizontal and down strengths `horizontal` (H) and `down` (D) (uT, e.g. the world model
/// at the drive's position and date). No attitude is used.
///
/// The closed form ([`closed_form`]: an ellipse in the horizontal components, a plane for the
/// vertical one) is fitted robustly ([`robust_fit`], on the level residual `((|h_xy| − H)² +
/// (h_z − D)²)^1/2`), then, with `refine`, refined by Gauss-Newton ([`level_gauss_newton`]) with MAD
/// rejection again ([`mad_reject`], on the stacked residual).
///
/// Refuses fewer than 12 samples, non-finite input, a horizontal field that does not turn (a
/// straight drive, a stuck sensor) or does not trace an ellipse, calibrated headings that do not
/// go round, an implausible `S`, too many outliers, a calibrated norm that still scatters (the
/// samples do not lie on an ellipsoid), and a vehicle that tilts too much (an aircraft banking in
/// its turns is no level vehicle, a car on an 8 % grade is).
pub fn fit_ellipsoid_level(m: &[[Real; 3]], horizontal: Real, down: Real, opts: &LevelOptions) -> Result<LevelFit, CalError> {
    let (h, d) = (horizontal, down);
    if !(h.is_finite() && d.is_finite() && h > 0.0) {
        return Err(CalError::InvalidParameter("the field's horizontal strength must be positive and finite"));
    }
    let strength = hypot(h, d);
    let n = m.len();
    if n < 12 {
        return Err(CalError::TooFewSamples { needed: 12, got: n });
    }
    if let Some(index) = m.iter().position(|s| !s.iter().all(|v| v.is_finite())) {
        return Err(CalError::NonFinite { index });
    }
    let pts: Vec<Vector3<Real>> = m.iter().map(|s| Vector3::from(*s)).collect();
    let horizontal_pts: Vec<Vector3<Real>> = pts.iter().map(|p| Vector3::new(p[0], p[1], 0.0)).collect();
    let spread = principal_spreads(&horizontal_pts);
    if !(spread[1] >= opts.min_spread * h) {
        return Err(CalError::HorizontalSpread { spread: spread[1], needed: opts.min_spread * h });
    }
    let level_residual = |x: &Params| -> Vec<Real> {
        match apply(&pts, x) {
            Some(cal) => cal.iter().map(|c| hypot(hypot(c[0], c[1]) - h, c[2] - d)).collect(),
            None => alloc::vec![Real::INFINITY; n],
        }
    };
    let (mut x, mut keep, _) = robust_fit(|k: &[bool], _: Option<&Params>| closed_form(&pts, k, h, d), level_residual, n, &opts.robust)?;
    if opts.refine {
        let x0 = x;
        let vw = opts.vertical_weight;
        let mut stacked = |x: &Params| -> Vec<Real> {
            match residuals(&pts, x, h, d) {
                Some((r_n, r_z)) => r_n.iter().zip(&r_z).map(|(a, b)| hypot(*a, vw * b)).collect(),
                None => alloc::vec![Real::INFINITY; n],
            }
        };
        // Every Gauss-Newton refit starts from the closed form.
        (x, keep, _) = mad_reject(
            &mut |k: &[bool], _: Option<&Params>| level_gauss_newton(&pts, k, &x0, h, d, vw),
            &mut stacked,
            None,
            keep,
            &opts.robust,
        )?;
        check_outliers(&keep, &opts.robust)?;
    }
    let (soft_iron, offset) = level_unpack(x.as_slice());
    let (det, s_cond) = (soft_iron.determinant(), cond_of(&soft_iron));
    let inliers = pts.iter().zip(&keep).filter(|(_, &k)| k).map(|(p, _)| p);
    let field = match FieldCalibration::of(soft_iron, offset, strength, inliers.clone(), n) {
        Some(field) if det > 0.0 && s_cond <= opts.max_axis_ratio => field,
        _ => return Err(CalError::ImplausibleSoftIronMatrix { cond: s_cond, det }),
    };
    let headings: Vec<Real> = inliers.map(|p| field.apply(p)).map(|c| atan2(-c[1], c[0])).collect();
    let (sectors, gap) = heading_coverage(&headings, opts.min_sector_weight);
    if sectors < opts.min_sectors || gap > opts.max_gap_deg {
        return Err(CalError::HeadingSectors {
            sectors,
            largest_gap_deg: gap,
            min_sectors: opts.min_sectors,
            max_gap_deg: opts.max_gap_deg,
        });
    }
    if !(field.after.rms_pct <= opts.max_rms_pct) {
        return Err(CalError::PoorFit { rms_pct: field.after.rms_pct });
    }
    // Over all samples whose field norm is as consistent as the inliers' (the norm does not depend
    // on the attitude): the rejection drops a banked aircraft's turns, but their norm is fine.
    let (r_n, r_z) = residuals(&pts, &x, h, d).ok_or(CalError::NotPositiveDefinite)?;
    let worst_inlier = r_n.iter().zip(&keep).filter(|(_, &k)| k).fold(0.0 as Real, |a, (r, _)| a.max(fabs(*r)));
    let vertical: Vec<Real> =
        r_n.iter().zip(&r_z).filter(|(r, _)| fabs(**r) <= worst_inlier).map(|(_, z)| fabs(*z)).collect();
    let r_z90 = quantile(&vertical, 0.9);
    let tilt_p90_deg = asin((r_z90 / h).min(1.0)).to_degrees();
    if tilt_p90_deg > opts.max_tilt_deg {
        return Err(CalError::TooMuchTilt { vertical_p90: r_z90, tilt_deg: tilt_p90_deg, limit_deg: opts.max_tilt_deg });
    }
    let rss: Real = r_n.iter().zip(&keep).filter(|(_, &k)| k).map(|(r, _)| r * r).sum();
    Ok(LevelFit {
        residual_rms: libm::Libm::<Real>::sqrt(rss / field.n_inliers as Real),
        field,
        horizontal: h,
        down: d,
        sectors,
        max_gap_deg: gap,
        spread_major: spread[0] / h,
        spread_minor: spread[1] / h,
        tilt_p90_deg,
        refined: opts.refine,
    })
}
