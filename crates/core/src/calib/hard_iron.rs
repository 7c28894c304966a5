//! Online estimate of a magnetometer's hard iron that needs no heading reference: as the vehicle
//! turns, the raw field `m` (body) lies on a sphere centred on the hard iron `b`,
//! `|m − b|² = B²`, and its component along the down direction `d` (body, from the filter's
//! tilt) is the field's vertical part, `dᵀ(m − b) = V`. Both are linear in `θ = (b, c, V)` with
//! `c = B² − |b|²`:
//!
//! * sphere: `2 mᵀb + c = |m|²`, scaled by `1 / (2|m|)` so that its residual is the radial
//!   error of the field in the magnetometer's unit;
//! * vertical: `dᵀb + V = dᵀm`.
//!
//! The sphere is only the start: a soft iron (the sensor's scale and cross-axis errors) turns it
//! into an ellipsoid, and the vertical field's share of it, which varies with the heading by a
//! few percent of the field, biases the sphere's centre by several µT (a tenth of the horizontal
//! field). Once the sphere has a solution, a second fit takes over: the component of `m − b`
//! along the levelled horizontal direction `g` of the corrected field (body) is the horizontal
//! field `H`, whatever the heading, `gᵀb + H = gᵀm`, beside the vertical row `dᵀb + V = dᵀm`:
//! the Gauss-Newton rows of the circle the levelled field traces, linearised at the latest
//! estimate (`g` is taken with it), so that the vertical field does not enter the horizontal
//! rows. Its horizontal hard iron is the centre of the levelled circle, the one the heading
//! needs (with the soft iron's coupling of the vertical field included).
//!
//! Level turns determine the horizontal hard iron (the levelled field traces a circle round it);
//! the vertical one and `V` only separate as the vehicle banks and pitches, where the vertical
//! hard iron also starts to bend the levelled field, so a weak prior holds it at zero (and `V` at
//! the world model's, when known) until the attitudes seen determine them. Square-root
//! information form with exponential forgetting in time ([`SqrtInfo`]), fed at most every
//! [`FEED_INTERVAL`] s so the result does not depend on the magnetometer's rate; per sample,
//! without allocation. Published only once the headings turned through cover the circle and the
//! horizontal hard iron is determined.

use crate::math::real::Real;
use nalgebra::{SVector, Vector3};

use super::harmonic::{sector_of, Excitation, N_SECTORS};
use super::lsq::SqrtInfo;
use crate::math::fmath::{exp, fabs, sin, sqrt};
use crate::math::rotation::wrap_pi;

/// Samples are taken into the fit at most this often, s.
pub const FEED_INTERVAL: Real = 0.1;
/// Time constant of the exponential forgetting, s: long against a circuit of turns, short enough
/// to follow a hard iron that changes (a load switched on for minutes).
pub const FORGET_TAU: Real = 300.0;
/// The fit is solved (and published) at most this often, s.
const SOLVE_INTERVAL: Real = 1.0;
/// A heading sector counts as occupied with this forgotten weight of samples (1 s of samples).
const MIN_SECTOR_WEIGHT: Real = 1.0 / FEED_INTERVAL;
/// Occupied sectors (of 12) and largest empty arc (deg) before a fit is published.
const MIN_SECTORS: usize = 10;
const MAX_GAP_DEG: Real = 60.0;
/// Prior standard deviation of the vertical hard iron, as a fraction of the mean raw field norm.
const PRIOR_VERTICAL_IRON: Real = 0.5;
/// Prior standard deviation of the vertical field about the world model's, as a fraction of its norm.
const PRIOR_VERTICAL_FIELD: Real = 0.1;
/// Largest one-sigma of the horizontal hard iron, as a fraction of the fitted horizontal field.
const MAX_SIGMA_FRACTION: Real = 0.02;
/// Largest RMS radial residual, as a fraction of the fitted field.
const MAX_RMS_FRACTION: Real = 0.15;
/// Largest relative difference of the fitted field's norm from the world model's, when known.
const MAX_NORM_MISMATCH: Real = 0.25;

/// The published hard iron and the field it leaves, in the magnetometer's unit.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct HardIronFit {
    /// The hard iron, body frame.
    pub offset: [Real; 3],
    /// Its one-sigma, body frame.
    pub sigma: [Real; 3],
    /// Norm of the field without it.
    pub norm: Real,
    /// Vertical (down) part of that field.
    pub vertical: Real,
    /// RMS residual of the fit (radial and vertical).
    pub rms: Real,
}

/// How far the hard-iron fit has come.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum HardIronStage {
    /// Collecting turns: no hard iron published yet.
    Collecting,
    /// A hard iron is published and corrects the magnetometer.
    Published,
}

impl HardIronStage {
    pub fn name(self) -> &'static str {
        match self {
            HardIronStage::Collecting => "collecting",
            HardIronStage::Published => "published",
        }
    }
}

/// What the hard-iron fit has seen and learned.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct HardIronState {
    pub stage: HardIronStage,
    /// Samples taken into the fit.
    pub samples: u64,
    /// Headings turned through, in full turns.
    pub turns: Real,
    /// Heading sectors occupied (with forgetting) and the largest empty arc; its `cond` is not
    /// used (the information of level turns is rank deficient by design, see the module docs).
    pub excitation: Excitation,
    /// The horizontal hard iron's largest one-sigma over the fitted horizontal field at the last
    /// solution (∞ before one).
    pub relative_sigma: Real,
    pub fit: Option<HardIronFit>,
}

/// What one sample did to the published hard iron.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Publication {
    None,
    /// The first hard iron was published.
    First,
    /// A new solution replaced the published one.
    Updated,
    /// No hard iron yet, and the raw field used meanwhile has just been refuted
    /// ([`crate::aiding::heading_sources::HeadingSources::correct_mag`]).
    Refuted,
}

/// The world model's field, where known: norm (magnetometer's unit) and dip (rad, down positive).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ExpectedField {
    pub norm: Real,
    pub dip: Real,
}

/// One recursive fit of `θ` (five parameters) and the headings its data cover.
#[derive(Clone, Copy, Debug)]
struct Fit5 {
    info: SqrtInfo<5>,
    sectors: [Real; N_SECTORS],
    /// Forgotten sum of raw field norms (one per sample).
    norm_sum: Real,
    samples: Real,
}

/// Which parameterisation a [`Fit5`] holds: `(b, c, V)` of the sphere or `(b, H, V)` of the
/// field components.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Model {
    Sphere,
    Components,
}

/// A solution with what decides its publication.
struct Solution {
    fit: HardIronFit,
    excitation: Excitation,
    relative_sigma: Real,
    publishable: bool,
}

impl Fit5 {
    fn new() -> Self {
        Self { info: SqrtInfo::new(), sectors: [0.0; N_SECTORS], norm_sum: 0.0, samples: 0.0 }
    }

    fn forget(&mut self, lambda: Real) {
        self.info.forget(lambda);
        self.norm_sum *= lambda;
        self.samples *= lambda;
        self.sectors.iter_mut().for_each(|w| *w *= lambda);
    }

    fn add(&mut self, rows: [(SVector<Real, 5>, Real); 2], norm: Real, yaw: Real) {
        for (h, y) in rows {
            self.info.add(&h, y);
        }
        self.norm_sum += norm;
        self.samples += 1.0;
        self.sectors[sector_of(yaw)] += 1.0;
    }

    /// The solution with the priors (module docs), `None` if there is none or it leaves no field.
    fn solve(&self, model: Model, expected: Option<ExpectedField>) -> Option<Solution> {
        if !(self.samples > 0.0) {
            return None;
        }
        let rms = sqrt(self.info.rss.max(0.0) / self.info.weight);
        let mean_norm = self.norm_sum / self.samples;
        let mut a = self.info;
        a.add(&SVector::from([0.0, 0.0, 1.0 / (PRIOR_VERTICAL_IRON * mean_norm), 0.0, 0.0]), 0.0);
        if let Some(e) = expected {
            let w = 1.0 / (PRIOR_VERTICAL_FIELD * e.norm);
            a.add(&SVector::from([0.0, 0.0, 0.0, 0.0, w]), w * e.norm * sin(e.dip));
        }
        let (x, var) = (a.solve(0.0)?, a.inverse_diag()?);
        let b = Vector3::new(x[0], x[1], x[2]);
        let (norm, horizontal) = match model {
            Model::Sphere => {
                let b2 = x[3] + b.norm_squared();
                let h2 = b2 - x[4] * x[4];
                if !(b2 > 0.0 && h2 > 0.0) {
                    return None;
                }
                (sqrt(b2), sqrt(h2))
            }
            Model::Components => {
                if !(x[3] > 0.0) {
                    return None;
                }
                (sqrt(x[3] * x[3] + x[4] * x[4]), x[3])
            }
        };
        // The residual scale is at least the field's resolution, so a noiseless record still
        // has a finite sigma to judge by.
        let scale = rms.max(1e-6 * norm);
        let sigma = [sqrt(var[0]) * scale, sqrt(var[1]) * scale, sqrt(var[2]) * scale];
        let relative_sigma = sigma[0].max(sigma[1]) / horizontal;
        let excitation = Excitation::from_parts(&self.sectors, MIN_SECTOR_WEIGHT, Real::INFINITY);
        let covered = excitation.sectors >= MIN_SECTORS && excitation.largest_gap_deg <= MAX_GAP_DEG;
        let determined = relative_sigma <= MAX_SIGMA_FRACTION && rms <= MAX_RMS_FRACTION * norm;
        let plausible = expected.map_or(true, |e| fabs(norm / e.norm - 1.0) <= MAX_NORM_MISMATCH);
        Some(Solution {
            fit: HardIronFit { offset: [b[0], b[1], b[2]], sigma, norm, vertical: x[4], rms },
            excitation,
            relative_sigma,
            publishable: covered && determined && plausible,
        })
    }
}

/// The online hard-iron fit (module docs).
#[derive(Clone, Copy, Debug)]
pub struct OnlineHardIron {
    expected: Option<ExpectedField>,
    sphere: Fit5,
    components: Fit5,
    /// The hard iron the component rows are linearised at: the latest solution, once there is one.
    linearised_at: Option<Vector3<Real>>,
    last_feed: Real,
    last_solve: Real,
    /// The heading integrated from the turn rate (rad, from zero) and its last sample time.
    yaw: Real,
    last_sample: Option<Real>,
    last_yaw: Option<Real>,
    turned: Real,
    samples: u64,
    excitation: Excitation,
    relative_sigma: Real,
    fit: Option<HardIronFit>,
}

impl OnlineHardIron {
    pub fn new(expected: Option<ExpectedField>) -> Self {
        Self {
            expected: expected.filter(|e| e.norm > 0.0 && e.norm.is_finite() && e.dip.is_finite()),
            sphere: Fit5::new(),
            components: Fit5::new(),
            linearised_at: None,
            last_feed: Real::NEG_INFINITY,
            last_solve: Real::NEG_INFINITY,
            yaw: 0.0,
            last_sample: None,
            last_yaw: None,
            turned: 0.0,
            samples: 0,
            excitation: Excitation::from_parts(&[0.0; N_SECTORS], MIN_SECTOR_WEIGHT, Real::INFINITY),
            relative_sigma: Real::INFINITY,
            fit: None,
        }
    }

    /// One raw field sample `m` at `t` (s) with the down direction `down` (unit, body) and the
    /// rate of turn about it `turn_rate` (rad/s, the gyro's, bias-corrected): the headings
    /// turned through are integrated from it, independent of any heading estimate. Returns
    /// whether it published a hard iron.
    pub fn update(&mut self, t: Real, m: &Vector3<Real>, down: &Vector3<Real>, turn_rate: Real) -> Publication {
        if let Some(last) = self.last_sample.filter(|&l| t > l) {
            self.yaw = wrap_pi(self.yaw + turn_rate * (t - last));
        }
        self.last_sample = Some(t);
        let yaw = self.yaw;
        if t - self.last_feed < FEED_INTERVAL || !m.iter().chain(down.iter()).all(|v| v.is_finite()) {
            return Publication::None;
        }
        let norm = m.norm();
        if !(norm > 0.0) {
            return Publication::None;
        }
        let dt = if self.last_feed.is_finite() { t - self.last_feed } else { 0.0 };
        self.last_feed = t;
        let lambda = exp(-dt / FORGET_TAU);
        self.sphere.forget(lambda);
        self.components.forget(lambda);
        let u = m / norm;
        let vertical = (SVector::from([down[0], down[1], down[2], 0.0, 1.0]), down.dot(m));
        self.sphere.add([(SVector::from([u[0], u[1], u[2], 0.5 / norm, 0.0]), 0.5 * norm), vertical], norm, yaw);
        if let Some(b) = self.linearised_at {
            // The levelled horizontal direction of the corrected field, in body axes.
            let r = m - b;
            let h = r - down * down.dot(&r);
            let hn = h.norm();
            if hn > 0.0 {
                let g = h / hn;
                self.components.add([(SVector::from([g[0], g[1], g[2], 1.0, 0.0]), g.dot(m)), vertical], norm, yaw);
            }
        }
        self.turned += self.last_yaw.map_or(0.0, |last| fabs(wrap_pi(yaw - last)));
        self.last_yaw = Some(yaw);
        self.samples += 1;
        if t - self.last_solve < SOLVE_INTERVAL {
            return Publication::None;
        }
        self.last_solve = t;
        let first = self.fit.is_none();
        match (self.solve(), first) {
            (false, _) => Publication::None,
            (true, true) => Publication::First,
            (true, false) => Publication::Updated,
        }
    }

    /// Solves both fits and publishes the better determined one: the component fit once its
    /// own data pass, the sphere until then; whether it published one.
    fn solve(&mut self) -> bool {
        let sphere = self.sphere.solve(Model::Sphere, self.expected);
        let components = self.components.solve(Model::Components, self.expected);
        let best = match (components, sphere) {
            (Some(c), _) if c.publishable => Some(c),
            (_, Some(s)) if s.publishable => Some(s),
            (c, s) => c.or(s),
        };
        let Some(best) = best else { return false };
        self.excitation = best.excitation;
        self.relative_sigma = best.relative_sigma;
        if best.publishable {
            // Linearised only at a solution the turns determine: rows taken at a poor one
            // would stay in the fit for its forgetting time.
            self.linearised_at = Some(Vector3::from(best.fit.offset));
            self.fit = Some(best.fit);
        }
        best.publishable
    }

    /// The published fit.
    pub fn fit(&self) -> Option<HardIronFit> {
        self.fit
    }

    /// `m` without the published hard iron (as it is before one is published).
    pub fn correct(&self, m: &Vector3<Real>) -> Vector3<Real> {
        match self.fit {
            Some(f) => m - Vector3::from(f.offset),
            None => *m,
        }
    }

    pub fn state(&self) -> HardIronState {
        HardIronState {
            stage: if self.fit.is_some() { HardIronStage::Published } else { HardIronStage::Collecting },
            samples: self.samples,
            turns: self.turned / (2.0 * crate::math::real::consts::PI),
            excitation: self.excitation,
            relative_sigma: self.relative_sigma,
            fit: self.fit,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::math::rotation::{dcm_from_quat, quat_from_euler, Euler};
    use nalgebra::{DMatrix, DVector, Matrix3};

    /// Earth's field of the tests (uT, NED): 26 uT horizontal, dip 57 degrees.
    const FIELD: [Real; 3] = [26.0, 3.0, 40.0];
    const HARD: [Real; 3] = [38.0, -30.0, 4.0];

    /// Deterministic pseudo-noise in [-1, 1].
    fn wobble(k: usize, j: usize) -> Real {
        libm::Libm::<Real>::sin(12.9898 * k as Real + 78.233 * j as Real) * 0.5 + libm::Libm::<Real>::sin(0.731 * (k * 7 + j * 3) as Real) * 0.5
    }

    /// A flight that turns at `rate` rad/s banked by `bank` (rad) with a slow pitch oscillation,
    /// magnetometer at 50 Hz through the soft iron `s` plus `HARD`, with `noise` uT: (t, m, down,
    /// turn rate about down, true attitude `C_b^n`).
    fn flight(seconds: Real, rate: Real, bank: Real, s: Matrix3<Real>, noise: Real) -> Vec<(Real, Vector3<Real>, Vector3<Real>, Real, Matrix3<Real>)> {
        let n = (seconds * 50.0) as usize;
        (0..n)
            .map(|k| {
                let t = k as Real * 0.02;
                let e = Euler::new(bank * libm::Libm::<Real>::sin(0.05 * t), 0.15 * libm::Libm::<Real>::sin(0.13 * t), wrap_pi(0.4 + rate * t));
                let c_bn = dcm_from_quat(&quat_from_euler(&e));
                let noise_v = Vector3::new(wobble(k, 0), wobble(k, 1), wobble(k, 2)) * noise;
                let m = s * (c_bn.transpose() * Vector3::from(FIELD)) + Vector3::from(HARD) + noise_v;
                let down = c_bn.row(2).transpose();
                (t, m, down, rate, c_bn)
            })
            .collect()
    }

    fn feed(fit: &mut OnlineHardIron, run: &[(Real, Vector3<Real>, Vector3<Real>, Real, Matrix3<Real>)]) -> Vec<(Real, Publication)> {
        run.iter().map(|(t, m, d, w, _)| (*t, fit.update(*t, m, d, *w))).filter(|(_, p)| *p != Publication::None).collect()
    }

    fn horizontal_error(offset: [Real; 3], truth: Vector3<Real>) -> Real {
        libm::Libm::<Real>::hypot(offset[0] - truth[0], offset[1] - truth[1])
    }

    #[test]
    fn sphere_stage_matches_a_batch_least_squares_solve() {
        // The sphere rows of the samples taken (every FEED_INTERVAL), weighted by their
        // forgetting, with the same priors, solved by nalgebra's SVD.
        let run = flight(200.0, 0.06, 0.5, Matrix3::identity(), 0.3);
        let mut fit = OnlineHardIron::new(Some(ExpectedField { norm: Vector3::from(FIELD).norm(), dip: 1.0 }));
        feed(&mut fit, &run);
        let mut taken = vec![];
        let mut last = Real::NEG_INFINITY;
        for (t, m, d, _, _) in &run {
            if t - last >= FEED_INTERVAL {
                taken.push((*t, *m, *d));
                last = *t;
            }
        }
        let t_end = taken.last().unwrap().0;
        let mut a = DMatrix::<Real>::zeros(2 * taken.len() + 2, 5);
        let mut y = DVector::<Real>::zeros(2 * taken.len() + 2);
        let mut norm_sum = (0.0, 0.0);
        for (k, (t, m, d)) in taken.iter().enumerate() {
            let w = libm::Libm::<Real>::sqrt(libm::Libm::<Real>::exp(-(t_end - t) / FORGET_TAU));
            let n = m.norm();
            let rows = [([m[0] / n, m[1] / n, m[2] / n, 0.5 / n, 0.0], 0.5 * n), ([d[0], d[1], d[2], 0.0, 1.0], d.dot(m))];
            for (j, (h, yy)) in rows.iter().enumerate() {
                for c in 0..5 {
                    a[(2 * k + j, c)] = w * h[c];
                }
                y[2 * k + j] = w * yy;
            }
            norm_sum.0 += w * w * n;
            norm_sum.1 += w * w;
        }
        let mean_norm = norm_sum.0 / norm_sum.1;
        let p = 2 * taken.len();
        a[(p, 2)] = 1.0 / (PRIOR_VERTICAL_IRON * mean_norm);
        let e = fit.expected.unwrap();
        let wv = 1.0 / (PRIOR_VERTICAL_FIELD * e.norm);
        a[(p + 1, 4)] = wv;
        y[p + 1] = wv * e.norm * libm::Libm::<Real>::sin(e.dip);
        let batch = a.svd(true, true).solve(&y, 1e-14).unwrap();
        let online = fit.sphere.solve(Model::Sphere, fit.expected).unwrap().fit;
        let b2 = batch[3] + batch[0] * batch[0] + batch[1] * batch[1] + batch[2] * batch[2];
        for i in 0..3 {
            assert!((online.offset[i] - batch[i]).abs() < 1e-7, "{i}: {:?} against {batch}", online.offset);
        }
        assert!((online.vertical - batch[4]).abs() < 1e-7 && (online.norm - libm::Libm::<Real>::sqrt(b2)).abs() < 1e-7);
    }

    #[test]
    fn a_hard_iron_twice_the_field_is_learned_from_banked_turns() {
        let run = flight(400.0, 0.06, 0.5, Matrix3::identity(), 0.3);
        let mut fit = OnlineHardIron::new(None);
        let events = feed(&mut fit, &run);
        let f = fit.fit().expect("published");
        assert!((f.offset.iter().zip(HARD).map(|(a, b)| (a - b).powi(2)).sum::<Real>()).sqrt() < 0.3, "{f:?}");
        assert!((f.norm - Vector3::from(FIELD).norm()).abs() < 0.3 && (f.vertical - FIELD[2]).abs() < 0.3, "{f:?}");
        // Published once the headings cover the circle (10 of 12 sectors occupied: nine sectors
        // turned through and one second into the tenth at 0.06 rad/s, 80 s), not before.
        let (t_first, first) = events[0];
        assert_eq!(first, Publication::First);
        assert!((79.0..82.0).contains(&t_first), "first published at {t_first} s");
        assert!(events[1..].iter().all(|(_, p)| *p == Publication::Updated));
    }

    #[test]
    fn the_component_fit_removes_the_soft_iron_bias_of_the_sphere() {
        // A soft iron whose cross-axis terms couple the vertical field into the horizontal axes
        // (as a sensor's misalignment does): the levelled circle is centred on HARD plus the
        // coupled vertical field, the offset the heading needs in level flight.
        let s = Matrix3::new(0.97, 0.035, 0.06, 0.035, 1.03, -0.07, 0.06, -0.07, 0.95);
        let run = flight(900.0, 0.06, 0.3, s, 0.3);
        let centre = Vector3::from(HARD) + s.column(2) * FIELD[2];
        let mut fit = OnlineHardIron::new(None);
        feed(&mut fit, &run);
        let sphere = fit.sphere.solve(Model::Sphere, None).unwrap().fit;
        let published = fit.fit().unwrap();
        let (e_sphere, e_fit) = (horizontal_error(sphere.offset, centre), horizontal_error(published.offset, centre));
        assert!(e_sphere > 1.0 && e_fit < 0.3 * e_sphere && e_fit < 0.6, "sphere {e_sphere}, published {e_fit}");
    }

    #[test]
    fn straight_flight_or_half_a_turn_publishes_nothing() {
        let mut straight = OnlineHardIron::new(None);
        assert!(feed(&mut straight, &flight(300.0, 0.0, 0.0, Matrix3::identity(), 0.3)).is_empty());
        let mut half = OnlineHardIron::new(None);
        assert!(feed(&mut half, &flight(52.0, 0.06, 0.3, Matrix3::identity(), 0.3)).is_empty());
        let st = half.state();
        assert_eq!(st.stage, HardIronStage::Collecting);
        assert!((st.turns - 0.5).abs() < 0.02 && st.excitation.sectors <= 7, "{st:?}");
        assert!(half.fit().is_none() && half.correct(&Vector3::new(1.0, 2.0, 3.0)) == Vector3::new(1.0, 2.0, 3.0));
    }
}
