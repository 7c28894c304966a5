//! Tests of the calibration fits against known distortions.

use crate::math::real::Real;
use super::ellipsoid::*;
use super::harmonic::*;
use super::*;
use nalgebra::{Matrix3, Quaternion, Rotation3, UnitQuaternion, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

const DEG: Real = PI / 180.0;
/// The paper's car fit (56) A, B, C, D plus an E, rad.
const TRUE_COEF: [Real; 5] = [0.2153, 0.1001, -0.2616, 0.0725, -0.0400];

fn gauss(rng: &mut ChaCha8Rng) -> Real {
    // Box-Muller; 1 − u keeps the logarithm finite.
    let (u, v): (Real, Real) = (rng.gen(), rng.gen());
    libm::Libm::<Real>::sqrt(-2.0 * libm::Libm::<Real>::log(1.0 - u)) * libm::Libm::<Real>::cos(TWO_PI * v)
}

/// Headings `psi_hat` turning `turns` times at an uneven rate, and the reference heading
/// `psi_ref = psi_hat + dpsi(psi_hat) + noise` (the model (8)-(9) read backwards).
fn swing(rng: &mut ChaCha8Rng, n: usize, turns: Real, noise: Real) -> (Vec<Real>, Vec<Real>) {
    let psi_hat: Vec<Real> = (0..n)
        .map(|k| {
            let s = k as Real / n as Real;
            wrap_2pi(TWO_PI * turns * s + 0.7 * libm::Libm::<Real>::sin(TWO_PI * 5.0 * s) + 1.0)
        })
        .collect();
    let psi_ref = psi_hat
        .iter()
        .map(|&p| wrap_2pi(p + harmonic_correction(&TRUE_COEF, p) + noise * gauss(rng)))
        .collect();
    (psi_hat, psi_ref)
}

/// Largest difference of two corrections over a 1° grid of headings (rad).
fn grid_diff(a: &[Real; 5], b: &[Real; 5]) -> Real {
    (0..360)
        .map(|k| {
            let p = k as Real * DEG;
            (harmonic_correction(a, p) - harmonic_correction(b, p)).abs()
        })
        .fold(0.0, Real::max)
}

#[test]
fn wrap_ranges() {
    assert_eq!(wrap_pi(PI), PI);
    assert_eq!(wrap_pi(-PI), PI);
    assert!((wrap_pi(359.0 * DEG - 1.0 * DEG) - (-2.0 * DEG)).abs() < 1e-12);
    assert!((wrap_pi(1.0 * DEG - 359.0 * DEG) - 2.0 * DEG).abs() < 1e-12);
    for k in -50..50 {
        let a = k as Real * 0.37;
        let w = wrap_2pi(a);
        assert!((0.0..TWO_PI).contains(&w));
        assert!((libm::Libm::<Real>::sin(w) - libm::Libm::<Real>::sin(a)).abs() < 1e-12);
        assert!((libm::Libm::<Real>::cos(w) - libm::Libm::<Real>::cos(a)).abs() < 1e-12);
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
    let tol = 4.0 * sigma * libm::Libm::<Real>::sqrt(2.0 / 2000.0);
    let err: Vec<Real> = fit
        .coefficients
        .iter()
        .zip(TRUE_COEF)
        .map(|(a, b)| a - b)
        .collect();
    std::println!("batch coefficient errors with 1 deg noise (rad): {err:?}, tol {tol}");
    assert!(err.iter().all(|e| e.abs() < tol));
    // The residual is the noise, the uncalibrated error is the distortion.
    assert!((fit.rms_residual / sigma - 1.0).abs() < 0.1);
    let rms_model = libm::Libm::<Real>::sqrt(
        ph.iter()
            .map(|&p| harmonic_correction(&TRUE_COEF, p).powi(2))
            .sum::<Real>()
            / 2000.0,
    );
    assert!((fit.rms_before - libm::Libm::<Real>::hypot(rms_model, sigma)).abs() < 0.05 * rms_model);
}

#[test]
fn batch_refuses_poor_data() {
    let lim = ExcitationLimits::default();
    let mut rng = ChaCha8Rng::seed_from_u64(2);
    // Straight drive: one heading with noise.
    let ph: Vec<Real> = (0..500).map(|_| 0.8 + 0.01 * gauss(&mut rng)).collect();
    let pr: Vec<Real> = ph.iter().map(|p| p + 0.1).collect();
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
    let ph: Vec<Real> = (0..400).map(|k| (k % 4) as Real * PI / 2.0).collect();
    let pr: Vec<Real> = ph.iter().map(|p| p + 0.1).collect();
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
    let ph: Vec<Real> = (0..600).map(|k| k as Real / 600.0 * PI).collect();
    let pr: Vec<Real> = ph.clone();
    assert!(matches!(
        fit_harmonic(&ph, &pr, &lim),
        Err(CalError::InsufficientExcitation { sectors: 6, largest_gap_deg, .. })
            if largest_gap_deg == 180.0
    ));
    // Constant field (a stuck magnetometer): psi_hat constant while the vehicle turns.
    let ph = std::vec![1.2; 300];
    let pr: Vec<Real> = (0..300).map(|k| k as Real * 0.05).collect();
    assert!(matches!(
        fit_harmonic(&ph, &pr, &lim),
        Err(CalError::InsufficientExcitation { sectors: 1, .. })
    ));
    // NaN, length, size.
    let (mut ph, pr) = swing(&mut rng, 300, 2.0, 0.01);
    ph[17] = Real::NAN;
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
    let mut ph: Vec<Real> = (0..400)
        .map(|_| 40.0 * DEG + 1.0 * DEG * gauss(&mut rng))
        .collect();
    let (turn_h, _) = swing(&mut rng, 3000, 4.0, 0.0);
    ph.extend(turn_h.iter().map(|p| p + 40.0 * DEG - 1.0));
    let pr: Vec<Real> = ph
        .iter()
        .map(|&p| p + harmonic_correction(&TRUE_COEF, p) + 1.5 * DEG * gauss(&mut rng))
        .collect();
    let ph: Vec<Real> = ph.iter().map(|p| p + 0.5 * DEG * gauss(&mut rng)).collect();
    let batch = fit_harmonic(&ph, &pr, &ExcitationLimits::default()).unwrap();

    let mut rls = HarmonicRls::new(RlsConfig::default()).unwrap();
    let mut visited = [0usize; N_SECTORS];
    let (mut first_pass, mut converged_at, mut within_at) = (None, None, None);
    let (mut worst_after_pass, mut worst_after_converged) = (0.0 as Real, 0.0 as Real);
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
    assert_eq!(rls.update(Real::NAN, 0.0), RlsStatus::NonFinite);
    assert_eq!(rls.updates(), 0);
    ph.iter().zip(&pr).for_each(|(&h, &r)| {
        rls.update(h, r);
    });
    let before = rls.clone();
    assert_eq!(rls.update(0.3, Real::INFINITY), RlsStatus::NonFinite);
    assert_eq!(rls.update(Real::NAN, 0.3), RlsStatus::NonFinite);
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
        let h = (k / 50 % 4) as Real * PI / 2.0 + 0.2;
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

/// Earth field at the Tabriz site, NED (uT), docs/simulator.md.
const EARTH: [Real; 3] = [26.4, 2.7, 39.9];

fn random_rotation(rng: &mut ChaCha8Rng) -> Rotation3<Real> {
    let q = Quaternion::new(gauss(rng), gauss(rng), gauss(rng), gauss(rng));
    UnitQuaternion::from_quaternion(q).to_rotation_matrix()
}

fn soft_iron_true() -> Matrix3<Real> {
    Matrix3::new(1.06, 0.05, -0.03, 0.05, 0.95, 0.07, -0.03, 0.07, 1.02)
}

fn hard_iron_true() -> Vector3<Real> {
    Vector3::new(12.0, -8.5, 17.0)
}

/// Samples `m = S C_n^b h_n + b + noise` over uniformly random orientations.
fn cloud(
    rng: &mut ChaCha8Rng,
    n: usize,
    s: &Matrix3<Real>,
    b: &Vector3<Real>,
    noise: Real,
) -> Vec<[Real; 3]> {
    let h = Vector3::from(EARTH);
    (0..n)
        .map(|_| {
            let e = Vector3::new(gauss(rng), gauss(rng), gauss(rng)) * noise;
            (s * (random_rotation(rng).inverse() * h) + b + e).into()
        })
        .collect()
}

fn rel_err_v(a: &Vector3<Real>, b: &Vector3<Real>) -> Real {
    (a - b).norm() / b.norm()
}

fn rel_err_m(a: &Matrix3<Real>, b: &Matrix3<Real>) -> Real {
    (a - b).norm() / b.norm()
}

fn strength() -> Real {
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
        assert!(rel_err_v(&fit.field.offset, &b) < 1e-8, "{}", fit.field.offset);
        assert!(rel_err_m(&fit.field.soft_iron, &s) < 1e-8, "{}", fit.field.soft_iron);
        assert!((fit.field.correction * fit.field.soft_iron - Matrix3::identity()).norm() < 1e-10);
        assert!(fit.field.after.max_pct < 1e-6);
        assert_eq!(fit.field.n_inliers, 300);
    }
    // Noise 0.125 uT (the scenario's magnetometer): errors far inside 5 %.
    let data = cloud(&mut rng, 2000, &s, &b, 0.125);
    let fit = fit_ellipsoid(&data, EllipsoidModel::Sym, &known).unwrap();
    let (eb, es) = (rel_err_v(&fit.field.offset, &b), rel_err_m(&fit.field.soft_iron, &s));
    std::println!("sym fit, 0.125 uT noise: offset error {eb:.2e}, soft-iron error {es:.2e}");
    assert!(eb < 0.005 && es < 0.005);
    // The residual norm spread is the noise; before calibration it is the distortion.
    let noise_pct = 100.0 * 0.125 / strength();
    assert!(fit.field.after.rms_pct < 1.3 * noise_pct && fit.field.after.rms_pct > 0.7 * noise_pct);
    assert!(fit.field.before.std_pct > 10.0);
    assert!(fit.field.n_inliers > 1950);
    // The calibrated field has the known norm.
    let mean_norm = data
        .iter()
        .map(|m| fit.field.apply(&Vector3::from(*m)).norm())
        .sum::<Real>()
        / data.len() as Real;
    assert!((mean_norm / strength() - 1.0).abs() < 1e-3);
}

#[test]
fn ellipsoid_scale_without_known_strength() {
    // det W = 1: S and B are the true ones up to the scale det(S)^(1/3).
    let mut rng = ChaCha8Rng::seed_from_u64(11);
    let (s, b) = (soft_iron_true(), hard_iron_true());
    let data = cloud(&mut rng, 500, &s, &b, 0.0);
    let fit = fit_ellipsoid(&data, EllipsoidModel::Sym, &EllipsoidOptions::default()).unwrap();
    let k = libm::Libm::<Real>::cbrt(s.determinant());
    assert!((fit.field.correction.determinant() - 1.0).abs() < 1e-10);
    assert!((fit.field.field_strength / (k * strength()) - 1.0).abs() < 1e-8);
    assert!(rel_err_m(&(fit.field.soft_iron * k), &s) < 1e-8);
    assert!(rel_err_v(&fit.field.offset, &b) < 1e-8);
}

#[test]
fn ellipsoid_reduced_models() {
    let mut rng = ChaCha8Rng::seed_from_u64(12);
    let b = hard_iron_true();
    // Sphere: offset and radius, W = I.
    let data = cloud(&mut rng, 50, &Matrix3::identity(), &b, 0.0);
    let fit = fit_ellipsoid(&data, EllipsoidModel::Eye, &EllipsoidOptions::default()).unwrap();
    assert!(rel_err_v(&fit.field.offset, &b) < 1e-10);
    assert!((fit.field.field_strength - strength()).abs() < 1e-8);
    assert_eq!(fit.field.correction, Matrix3::identity());
    // Axis-aligned ellipsoid.
    let sd = Matrix3::from_diagonal(&Vector3::new(1.07, 0.94, 1.01));
    let known = EllipsoidOptions {
        expected_strength: Some(strength()),
        ..Default::default()
    };
    let data = cloud(&mut rng, 100, &sd, &b, 0.0);
    let fit = fit_ellipsoid(&data, EllipsoidModel::Diag, &known).unwrap();
    assert!(rel_err_v(&fit.field.offset, &b) < 1e-10);
    assert!(rel_err_m(&fit.field.soft_iron, &sd) < 1e-10);
    assert_eq!(fit.field.correction[(0, 1)], 0.0);
    // A reduced model on fully distorted data leaves a residual the full one removes.
    let data = cloud(&mut rng, 500, &soft_iron_true(), &b, 0.0);
    let eye = fit_ellipsoid(&data, EllipsoidModel::Eye, &known).unwrap();
    let diag = fit_ellipsoid(&data, EllipsoidModel::Diag, &known).unwrap();
    let sym = fit_ellipsoid(&data, EllipsoidModel::Sym, &known).unwrap();
    assert!(
        eye.field.after.rms_pct > diag.field.after.rms_pct && diag.field.after.rms_pct > 1e3 * sym.field.after.rms_pct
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
    let deg = crate::math::real::consts::PI / 180.0;
    // Sectors 0, 1 and 6 with 3 samples each, sector 9 with 2 (below the weight): the widest
    // empty run is sectors 7-11 (5 sectors, 150°).
    let mut psi: Vec<Real> = [5.0, 35.0, 185.0].iter().flat_map(|&a| [a * deg; 3]).collect();
    psi.extend([275.0 * deg, 276.0 * deg, -355.0 * deg]);
    assert_eq!(heading_coverage(&psi, 3.0), (3, 150.0));
    // With the same rule as the batch fit's excitation test.
    let turn: Vec<Real> = (0..360).map(|k| k as Real * deg).collect();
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
    let data: Vec<[Real; 3]> = (0..n)
        .map(|k| {
            let yaw = TWO_PI * k as Real / 750.0;
            let (roll, pitch) = (0.44 * libm::Libm::<Real>::sin(k as Real * 0.013), 0.3 * libm::Libm::<Real>::sin(k as Real * 0.0071 + 1.0));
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
    assert!(rel_err_v(&fit.field.offset, &b) < 0.02, "offset {:?}", fit.field.offset);
    assert!(rel_err_m(&fit.field.soft_iron, &s) < 0.005, "soft iron {}", fit.field.soft_iron);
    assert!(fit.field.n_inliers <= n - 500, "the disturbed block is rejected: {} inliers", fit.field.n_inliers);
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
            rel_err_v(&robust.field.offset, &b),
            rel_err_m(&robust.field.soft_iron, &s),
        );
        let (pb, ps) = (
            rel_err_v(&plain.field.offset, &b),
            rel_err_m(&plain.field.soft_iron, &s),
        );
        std::println!(
            "5 % outliers ({name}): robust offset {eb:.2e} soft {es:.2e} ({} inliers, {} \
             rounds); plain (no spikes) offset {pb:.2e} soft {ps:.2e}",
            robust.field.n_inliers,
            robust.robust_iterations
        );
        assert!(eb < 0.01 && es < 0.01);
        assert!(pb > 3.0 * eb && ps > 3.0 * es);
        assert!(robust.field.n_inliers <= 2000 - 100 && robust.field.n_inliers > 1850);
    }
}

#[test]
fn ellipsoid_refuses_degenerate_data() {
    let mut rng = ChaCha8Rng::seed_from_u64(14);
    let b = hard_iron_true();
    let opts = EllipsoidOptions::default();
    // Level driving: the body yaws only, so the samples lie on a circle in a plane.
    let h = Vector3::from(EARTH);
    let planar: Vec<[Real; 3]> = (0..500)
        .map(|k| {
            let r = Rotation3::from_axis_angle(&Vector3::z_axis(), k as Real * 0.05);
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
    data[42][1] = Real::NAN;
    assert_eq!(
        fit_ellipsoid(&data, EllipsoidModel::Sym, &opts),
        Err(CalError::NonFinite { index: 42 })
    );
    // A hyperboloid x² + y² − z²/4 = 1 is not an ellipsoid.
    let hyper: Vec<[Real; 3]> = (0..400)
        .map(|k| {
            let (a, t) = (k as Real * 0.7, -1.0 + 2.0 * (k as Real / 400.0));
            let r = libm::Libm::<Real>::sqrt(1.0 + t * t);
            [30.0 * r * libm::Libm::<Real>::cos(a), 30.0 * r * libm::Libm::<Real>::sin(a), 60.0 * t]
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
    let drive = |amp: Real| -> Vec<[Real; 3]> {
        (0..2000)
            .map(|k| {
                let t = k as Real;
                let r = Rotation3::from_euler_angles(
                    amp * DEG * libm::Libm::<Real>::sin(t * 0.013),
                    amp * DEG * libm::Libm::<Real>::sin(t * 0.0071),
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
        assert!(fit.coverage >= 0.1 && fit.field.after.rms_pct < fit.field.before.rms_pct);
        assert!(rel_err_v(&fit.field.offset, &b) < 1e-3 && rel_err_m(&fit.field.soft_iron, &s) < 1e-4, "{:?} {}", fit.field.offset, fit.field.soft_iron);
    }
    // A stationary sensor: an isotropic noise blob has spread ratio near 1, and a small
    // sphere through it fits badly.
    let mut rng = ChaCha8Rng::seed_from_u64(16);
    let blob: Vec<[Real; 3]> = (0..500)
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

// ---------------------------------------------------------------- vector and level fits

#[test]
fn vector_fit_recovers_a_general_distortion_and_drops_a_held_disturbance() {
    use super::vector::*;
    let mut rng = ChaCha8Rng::seed_from_u64(40);
    // A mounting rotation makes S general (not symmetric).
    let s = Rotation3::from_euler_angles(0.02, -0.03, 0.05).matrix() * soft_iron_true();
    let b = hard_iron_true();
    let h = Vector3::from(EARTH);
    let (mut m, mut p) = (Vec::new(), Vec::new());
    for i in 0..3000 {
        let c_nb = random_rotation(&mut rng).inverse();
        let e = Vector3::new(gauss(&mut rng), gauss(&mut rng), gauss(&mut rng)) * 0.1;
        // 20 % of the samples carry a switched load of 8 uT (body frame).
        let load = if i % 5 == 0 { Vector3::new(8.0, 0.0, -3.0) } else { Vector3::zeros() };
        p.push(<[Real; 3]>::from(c_nb * h));
        m.push(<[Real; 3]>::from(s * (c_nb * h) + b + e + load));
    }
    let fit = fit_vector(&m, &p, &VectorOptions::default()).unwrap();
    assert!((fit.field.offset - b).norm() < 0.02, "{}", fit.field.offset);
    assert!((fit.field.soft_iron - s).norm() < 1e-3);
    assert_eq!(fit.field.n_inliers, 2400);
    assert!((fit.field.correction * fit.field.soft_iron - Matrix3::identity()).norm() < 1e-12);
    // The residual of the inliers is the noise, 0.1 uT per axis.
    assert!((fit.residual_rms - 0.1 * libm::Libm::<Real>::sqrt(3.0)).abs() < 0.01, "{}", fit.residual_rms);
    assert!(fit.sigma_offset > 0.0 && fit.sigma_offset < 0.01);
    // A vehicle that only yaws: the general model needs tilt, the level model does not.
    let yaw_only: Vec<[Real; 3]> = (0..600)
        .map(|k| (Rotation3::from_axis_angle(&Vector3::z_axis(), k as Real * 0.02).inverse() * h).into())
        .collect();
    let m_level: Vec<[Real; 3]> = yaw_only.iter().map(|q| (s * Vector3::from(*q) + b).into()).collect();
    match fit_vector(&m_level, &yaw_only, &VectorOptions::default()) {
        Err(CalError::ExpectedFieldSpread { direction: 3, .. }) => {}
        other => panic!("{other:?}"),
    }
    let level = VectorOptions { model: VectorModel::Level, ..VectorOptions::default() };
    assert!(fit_vector(&m_level, &yaw_only, &level).is_ok());
}

#[test]
fn level_closed_form_is_exact_on_a_level_drive() {
    use super::level::*;
    // Symmetric S, turning level: m = S [H cos psi, -H sin psi, D] + b.
    let s = soft_iron_true();
    let b = hard_iron_true();
    let (hh, d) = (libm::Libm::<Real>::hypot(EARTH[0], EARTH[1]), EARTH[2]);
    let m: Vec<[Real; 3]> = (0..2000)
        .map(|k| {
            let psi = k as Real * 0.01 + 0.3 * libm::Libm::<Real>::sin(k as Real * 0.007);
            (s * Vector3::new(hh * libm::Libm::<Real>::cos(psi), -hh * libm::Libm::<Real>::sin(psi), d) + b).into()
        })
        .collect();
    let opts = LevelOptions { refine: false, ..LevelOptions::default() };
    let fit = fit_ellipsoid_level(&m, hh, d, &opts).unwrap();
    // What a level vehicle determines: S with S_zz = 1, b_z the effective vertical offset.
    let mut s_level = s;
    s_level[(2, 2)] = 1.0;
    let b_level = b + Vector3::new(0.0, 0.0, (s[(2, 2)] - 1.0) * d);
    assert!((fit.field.soft_iron - s_level).norm() < 1e-9, "{}", fit.field.soft_iron);
    assert!((fit.field.offset - b_level).norm() < 1e-8, "{}", fit.field.offset);
    assert_eq!((fit.sectors, fit.field.n_inliers), (12, 2000));
    // Gauss-Newton from there stays on the exact solution.
    let refined = fit_ellipsoid_level(&m, hh, d, &LevelOptions::default()).unwrap();
    assert!((refined.field.offset - b_level).norm() < 1e-8 && refined.refined);
    // A straight drive is refused before any fit.
    let straight = alloc::vec![m[0]; 100];
    assert!(matches!(fit_ellipsoid_level(&straight, hh, d, &opts), Err(CalError::HorizontalSpread { .. })));
}
