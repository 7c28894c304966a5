//! Robust least squares of the field calibrations (the attitude-aided vector fit, the level
//! ellipsoid and the 3-D ellipsoid): two starts (all samples, and a trimmed fit), each followed by
//! reject-and-refit on a one-sided MAD test, the start with the smaller median residual winning.
//! Each refit is given the previous solution of its start, which an iterative fit (the
//! ellipsoid's refinement) starts from.
//!
//! A disturbance held during a steady attitude (an aircraft's electrical load in a long turn) is
//! partly absorbed by a fit started from all samples, and its residuals no longer stand out; the
//! trimmed start, fitted to the best part of the residuals only, keeps it out.

use crate::math::real::Real;
use alloc::vec::Vec;

use super::CalError;

/// Median of `v` (the mean of the two middle values for an even count; NaN when empty).
pub fn median(v: &[Real]) -> Real {
    quantile(v, 0.5)
}

/// The `q`-quantile of `v` (0 ≤ q ≤ 1), linear interpolation between the order statistics at
/// `(n − 1) q` (NaN when empty).
pub fn quantile(v: &[Real], q: Real) -> Real {
    if v.is_empty() {
        return Real::NAN;
    }
    let mut work = v.to_vec();
    let h = (work.len() - 1) as Real * q;
    let lo = (h as usize).min(work.len() - 1);
    let (_, &mut a, upper) = work.select_nth_unstable_by(lo, Real::total_cmp);
    let t = h - lo as Real;
    if t == 0.0 || upper.is_empty() {
        return a;
    }
    let b = upper.iter().copied().fold(Real::INFINITY, Real::min);
    // numpy's form of the interpolation, exact at both ends.
    if t >= 0.5 {
        b - (b - a) * (1.0 - t)
    } else {
        a + (b - a) * t
    }
}

/// Settings of [`robust_fit`].
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RobustOptions {
    /// A sample is rejected when its residual exceeds the median of the kept ones by more than
    /// `k_mad` robust σ (1.4826 MAD, floored at `min_sigma`).
    pub k_mad: Real,
    /// Floor of the robust σ, in the residual's unit: nearly noise-free data then do not reject
    /// good samples for rounding.
    pub min_sigma: Real,
    /// Reject-and-refit rounds at most (the trimmed start takes twice as many).
    pub max_iter: usize,
    /// Refused when more of the samples than this are rejected; the trimmed start keeps the best
    /// `1 − max_outlier_fraction` of them (at least half).
    pub max_outlier_fraction: Real,
    /// Refused when fewer samples than this are kept.
    pub min_inliers: usize,
}

/// Samples kept by trimmed least squares: refit on the `fraction` smallest residuals until the
/// set no longer changes (concentration steps).
fn trimmed<S>(
    solve: &mut impl FnMut(&[bool], Option<&S>) -> Result<S, CalError>,
    residual: &mut impl FnMut(&S) -> Vec<Real>,
    n: usize,
    fraction: Real,
    max_iter: usize,
) -> Result<(S, Vec<bool>), CalError> {
    let mut keep = alloc::vec![true; n];
    let mut sol = solve(&keep, None)?;
    for _ in 0..2 * max_iter {
        let r = residual(&sol);
        let limit = quantile(&r, fraction);
        let new: Vec<bool> = r.iter().map(|&v| v <= limit).collect();
        if new == keep {
            break;
        }
        keep = new;
        sol = solve(&keep, Some(&sol))?;
    }
    Ok((sol, keep))
}

/// Least squares on `keep` (from `start`, a solution near it), then reject the residuals above
/// median + `k_mad` MAD (of the kept samples, the robust σ floored at `min_sigma`) and refit until
/// the set is stable, at most `max_iter` rounds. Returns the solution, the samples kept and the
/// refits after the first.
pub fn mad_reject<S>(
    solve: &mut impl FnMut(&[bool], Option<&S>) -> Result<S, CalError>,
    residual: &mut impl FnMut(&S) -> Vec<Real>,
    start: Option<&S>,
    mut keep: Vec<bool>,
    opts: &RobustOptions,
) -> Result<(S, Vec<bool>, usize), CalError> {
    let mut sol = solve(&keep, start)?;
    let mut rounds = 0;
    for round in 0..opts.max_iter.max(1) {
        if round > 0 {
            sol = solve(&keep, Some(&sol))?;
            rounds = round;
        }
        let r = residual(&sol);
        let kept: Vec<Real> = r.iter().zip(&keep).filter(|(_, &k)| k).map(|(v, _)| *v).collect();
        if kept.is_empty() {
            break;
        }
        let med = median(&kept);
        let dev: Vec<Real> = kept.iter().map(|v| crate::math::fmath::fabs(v - med)).collect();
        let limit = med + opts.k_mad * (1.4826 * median(&dev)).max(opts.min_sigma);
        let new: Vec<bool> = r.iter().map(|&v| v <= limit).collect();
        if new == keep {
            break;
        }
        keep = new;
    }
    Ok((sol, keep, rounds))
}

/// Refuses ([`CalError::TooManyOutliers`]) when the kept samples are fewer than
/// `1 − max_outlier_fraction` of all or fewer than `min_inliers`.
pub fn check_outliers(keep: &[bool], opts: &RobustOptions) -> Result<(), CalError> {
    let (n, n_in) = (keep.len(), keep.iter().filter(|&&k| k).count());
    if (n_in as Real) < (1.0 - opts.max_outlier_fraction) * n as Real || n_in < opts.min_inliers {
        return Err(CalError::TooManyOutliers {
            outliers: n - n_in,
            samples: n,
            max_fraction: opts.max_outlier_fraction,
        });
    }
    Ok(())
}

/// Robust least squares of `n` samples from two starts (see the module documentation).
/// `solve(keep, near)` fits the kept samples (an iterative fit from `near`, the previous solution
/// of the same start, where there is one), `residual(solution)` gives every sample's residual
/// (n). A trimmed start whose fit fails leaves the start from all samples. Returns the solution,
/// the samples kept and the winning start's reject-and-refit rounds, or
/// [`CalError::TooManyOutliers`].
pub fn robust_fit<S>(
    mut solve: impl FnMut(&[bool], Option<&S>) -> Result<S, CalError>,
    mut residual: impl FnMut(&S) -> Vec<Real>,
    n: usize,
    opts: &RobustOptions,
) -> Result<(S, Vec<bool>, usize), CalError> {
    let fraction = (1.0 - opts.max_outlier_fraction).max(0.5);
    let trim = trimmed(&mut solve, &mut residual, n, fraction, opts.max_iter);
    let all = mad_reject(&mut solve, &mut residual, None, alloc::vec![true; n], opts)?;
    let from_trim = trim.and_then(|(near, keep)| mad_reject(&mut solve, &mut residual, Some(&near), keep, opts));
    let best = match from_trim {
        // Ties keep the start from all samples.
        Ok(t) if median(&residual(&t.0)) < median(&residual(&all.0)) => t,
        _ => all,
    };
    check_outliers(&best.1, opts)?;
    Ok(best)
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    /// The quantile from a full sort, written independently of the selection above.
    fn sorted_quantile(v: &[Real], q: Real) -> Real {
        let mut s = v.to_vec();
        s.sort_by(Real::total_cmp);
        let h = (s.len() - 1) as Real * q;
        let (lo, hi) = (h.floor() as usize, h.ceil() as usize);
        s[lo] + (s[hi] - s[lo]) * (h - lo as Real)
    }

    #[test]
    fn quantiles_match_a_full_sort() {
        let mut rng = ChaCha8Rng::seed_from_u64(30);
        for n in 1..60 {
            let v: Vec<Real> = (0..n).map(|_| rng.gen_range(-5.0..5.0)).collect();
            for &q in &[0.0, 0.1, 0.5, 0.6, 0.9, 1.0] {
                assert!((quantile(&v, q) - sorted_quantile(&v, q)).abs() < 1e-12, "n {n} q {q}");
            }
        }
        assert_eq!(median(&[3.0, 1.0, 2.0, 10.0]), 2.5);
        assert!(median(&[]).is_nan());
    }

    #[test]
    fn a_held_disturbance_is_rejected() {
        // A level of 1.0 with noise, and 30 % of the samples held at 1.6: the mean of all samples
        // sits between the two; the MAD test drops the held samples and the refit finds the level.
        let mut rng = ChaCha8Rng::seed_from_u64(31);
        let n = 1000;
        let y: Vec<Real> = (0..n).map(|i| if i % 10 < 3 { 1.6 } else { 1.0 } + rng.gen_range(-0.01..0.01)).collect();
        let solve = |keep: &[bool], _: Option<&Real>| {
            let (s, c) = y.iter().zip(keep).filter(|(_, &k)| k).fold((0.0, 0.0), |(s, c), (v, _)| (s + v, c + 1.0));
            Ok(s / c)
        };
        let residual = |x: &Real| y.iter().map(|v| (v - x).abs()).collect::<Vec<Real>>();
        let opts = RobustOptions { k_mad: 5.0, min_sigma: 1e-9, max_iter: 10, max_outlier_fraction: 0.4, min_inliers: 12 };
        let (level, keep, _) = robust_fit(solve, residual, n, &opts).unwrap();
        assert!((level - 1.0).abs() < 2e-3, "{level}");
        assert!(keep.iter().enumerate().all(|(i, &k)| k == (i % 10 >= 3)));
        // More outliers than allowed: refused, naming the count.
        let strict = RobustOptions { max_outlier_fraction: 0.2, ..opts };
        match robust_fit(solve, residual, n, &strict) {
            Err(CalError::TooManyOutliers { outliers, samples: 1000, .. }) => assert!(outliers >= 300),
            other => panic!("{other:?}"),
        }
    }
}
