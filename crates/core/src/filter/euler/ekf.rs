//! The paper's Extended Kalman Filter baseline (docs/theory.md) on Euler angles, with
//! optional gyroscope-bias states: the [`EulerFilter`] with a covariance-based correction.
//!
//! The covariance is propagated with the Jacobian of the Euler kinematics (4) (blockwise, since
//! `F = [[I + J dt, −E dt], [0, I]]`); each direct measurement (levelled roll/pitch, calibrated
//! heading, GPS course) observes one state, so `H` is a unit row and the update is a cheap
//! scalar one; the GPS acceleration is a 3-vector update. With `gyro_bias = false` the bias
//! block of the covariance stays zero, which is exactly the paper's 3-state filter.

use crate::math::real::{Real, MAX_ANGLE_VAR};
use nalgebra::{Matrix3, Matrix3x6, Matrix6, Vector3, Vector6};

use crate::filter::euler::{Correction, EulerFilter, FilterSettings};
use crate::filter::kalman::{forget, forget_heading, vector_update, BIAS_Z};
use crate::math::fmath::sqrt;
use crate::math::kinematics::linearisation;
use crate::math::rotation::Euler;

/// EKF settings: the noise statistics of [`FilterSettings`].
pub type EkfSettings = FilterSettings;

/// The EKF.
pub type Ekf = EulerFilter<KalmanCorrection>;

impl Ekf {
    pub fn new(settings: EkfSettings) -> Result<Self, &'static str> {
        EulerFilter::with_correction(settings, KalmanCorrection { p: Matrix6::zeros() })
    }
}

/// The time update `P ← F P Fᵀ + Q dt` of the error covariance of the Euler-angle state over
/// `dt` s at the attitude `e` with the body rate `w` (rad/s): the EKF's, and the MPO's
/// covariance of its actual (non-optimal) gain.
pub(crate) fn propagate_covariance(p: &mut Matrix6<Real>, s: &FilterSettings, e: &Euler, w: &Vector3<Real>, dt: Real) {
    let (em, j, _) = linearisation(e, w);
    propagate_covariance_linearised(p, s, &em, &j, dt);
}

/// [`propagate_covariance`] given the linearisation `(E, J)` of the Euler kinematics.
///
/// `F P Fᵀ` with `F = [[Φ, Γ], [0, I]]`, `Φ = I + J dt`, `Γ = −E dt`, blockwise, and with the
/// entries of `J` and `E` that are zero or one by construction
/// ([`crate::math::kinematics::linearisation_sin_cos`]: `E₀₀ = 1`, `E₁₀ = E₂₀ = 0`, `J`'s last
/// column and `J₁₁` zero) left out of the products: the terms they would add are exact zeros,
/// so the sums are the full products' in the same order.
pub(crate) fn propagate_covariance_linearised(p: &mut Matrix6<Real>, s: &FilterSettings, em: &Matrix3<Real>, j: &Matrix3<Real>, dt: Real) {
    // Φ = [[φ00, φ01, 0], [φ10, 1, 0], [φ20, φ21, 1]].
    let (f00, f01, f10, f20, f21) = (1.0 + j[(0, 0)] * dt, j[(0, 1)] * dt, j[(1, 0)] * dt, j[(2, 0)] * dt, j[(2, 1)] * dt);
    // Γ = [[−dt, γ01, γ02], [0, γ11, γ12], [0, γ21, γ22]].
    let g00 = -dt;
    let (g01, g02) = (-em[(0, 1)] * dt, -em[(0, 2)] * dt);
    let (g11, g12) = (-em[(1, 1)] * dt, -em[(1, 2)] * dt);
    let (g21, g22) = (-em[(2, 1)] * dt, -em[(2, 2)] * dt);
    let paa = p.fixed_view::<3, 3>(0, 0).into_owned();
    let pab = p.fixed_view::<3, 3>(0, 3).into_owned();
    let pbb = p.fixed_view::<3, 3>(3, 3).into_owned();
    // Φ M and Γ M, column by column.
    let phi_mul = |m: &Matrix3<Real>| {
        Matrix3::from_fn(|r, c| match r {
            0 => f00 * m[(0, c)] + f01 * m[(1, c)],
            1 => f10 * m[(0, c)] + m[(1, c)],
            _ => f20 * m[(0, c)] + f21 * m[(1, c)] + m[(2, c)],
        })
    };
    let gam_mul = |m: &Matrix3<Real>| {
        Matrix3::from_fn(|r, c| match r {
            0 => g00 * m[(0, c)] + g01 * m[(1, c)] + g02 * m[(2, c)],
            1 => g11 * m[(1, c)] + g12 * m[(2, c)],
            _ => g21 * m[(1, c)] + g22 * m[(2, c)],
        })
    };
    let top = phi_mul(&pab) + gam_mul(&pbb);
    let a = phi_mul(&paa) + gam_mul(&pab.transpose());
    // A Φᵀ + top Γᵀ.
    let a_phi_t = Matrix3::from_fn(|r, c| match c {
        0 => a[(r, 0)] * f00 + a[(r, 1)] * f01,
        1 => a[(r, 0)] * f10 + a[(r, 1)],
        _ => a[(r, 0)] * f20 + a[(r, 1)] * f21 + a[(r, 2)],
    });
    let top_gam_t = Matrix3::from_fn(|r, c| match c {
        0 => top[(r, 0)] * g00 + top[(r, 1)] * g01 + top[(r, 2)] * g02,
        1 => top[(r, 1)] * g11 + top[(r, 2)] * g12,
        _ => top[(r, 1)] * g21 + top[(r, 2)] * g22,
    });
    // E Eᵀ, symmetric (its products commute).
    let e_et = |r: usize, c: usize| match (r, c) {
        (0, 0) => 1.0 + em[(0, 1)] * em[(0, 1)] + em[(0, 2)] * em[(0, 2)],
        (0, _) => em[(0, 1)] * em[(c, 1)] + em[(0, 2)] * em[(c, 2)],
        (_, 0) => em[(r, 1)] * em[(0, 1)] + em[(r, 2)] * em[(0, 2)],
        _ => em[(r, 1)] * em[(c, 1)] + em[(r, 2)] * em[(c, 2)],
    };
    let qg = s.noise.gyro_noise * s.noise.gyro_noise * dt;
    let new_paa = a_phi_t + top_gam_t + Matrix3::from_fn(|r, c| e_et(r, c) * qg);
    let new_paa = (new_paa + new_paa.transpose()) * 0.5;
    p.fixed_view_mut::<3, 3>(0, 0).copy_from(&new_paa);
    p.fixed_view_mut::<3, 3>(0, 3).copy_from(&top);
    p.fixed_view_mut::<3, 3>(3, 0).copy_from(&top.transpose());
    if s.noise.gyro_bias {
        let qb = s.noise.bias_walk * s.noise.bias_walk * dt;
        for i in 3..6 {
            p[(i, i)] += qb;
        }
    }
    cap_angle_variances(p);
}

/// Caps the angle variances at [`MAX_ANGLE_VAR`] (no real run reaches it: the Euler MPO, diverged
/// on BROAD's hand-held trial 18, reaches 4e11 rad²) by scaling the row and column of each one
/// above it (a congruence with a diagonal matrix: `P` stays positive semi-definite). Without it,
/// a diverged MPO, or body rates of 1e3-1e100 rad/s (absurd but finite input), let the
/// linearised transition grow the covariance until it overflowed to inf and NaN.
fn cap_angle_variances(p: &mut Matrix6<Real>) {
    for i in 0..3 {
        let v = p[(i, i)];
        if v > MAX_ANGLE_VAR {
            let k = sqrt(MAX_ANGLE_VAR / v);
            for j in 0..6 {
                p[(i, j)] *= k;
                p[(j, i)] *= k;
            }
            p[(i, i)] = MAX_ANGLE_VAR;
        }
    }
}

/// The Kalman covariance and its updates.
#[derive(Clone, Copy, Debug)]
pub struct KalmanCorrection {
    p: Matrix6<Real>,
}

impl Correction for KalmanCorrection {
    fn init(&mut self, _s: &FilterSettings, p0: &Matrix6<Real>) {
        self.p = *p0;
    }

    fn reset_heading(&mut self, var: Real) {
        forget_heading(&mut self.p, var);
    }

    fn reset_heading_bias(&mut self, var: Real) {
        forget(&mut self.p, BIAS_Z, var);
    }

    fn predict(&mut self, s: &FilterSettings, e: &Euler, w: &Vector3<Real>, dt: Real) -> u32 {
        propagate_covariance(&mut self.p, s, e, w, dt);
        0
    }

    fn predict_linearised(&mut self, s: &FilterSettings, _e: &Euler, em: &Matrix3<Real>, j: &Matrix3<Real>, _w: &Vector3<Real>, dt: Real) -> u32 {
        propagate_covariance_linearised(&mut self.p, s, em, j, dt);
        0
    }

    fn covariance(&self) -> &Matrix6<Real> {
        &self.p
    }

    fn scalar(&mut self, _s: &FilterSettings, i: usize, nu: Real, r: Real, _dt: Real) -> Vector6<Real> {
        let s = self.p[(i, i)] + r;
        let s_inv = 1.0 / s;
        let c: Vector6<Real> = self.p.column(i).into_owned();
        // P − K S Kᵀ = P − c cᵀ / S (K = c / S), symmetric by construction, in place.
        self.p.ger(-s_inv, &c, &c, 1.0);
        c * (nu * s_inv)
    }

    fn vector(&mut self, _s: &FilterSettings, h: &Matrix3x6<Real>, nu: &Vector3<Real>, r: Real, _dt: Real) -> Option<Vector6<Real>> {
        vector_update(&mut self.p, h, nu, r)
    }

    fn fresh(&self) -> Self {
        Self { p: Matrix6::zeros() }
    }

    fn same_settings(&self, _other: &Self) -> bool {
        true
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::driver::{run, Output, Streams};
    use crate::math::rotation::wrap_pi;
    use crate::model::noise::NoiseSettings;
    use crate::math::kinematics::propagate_quat;
    use crate::math::rotation::{dcm_from_quat, euler_from_quat};
    use nalgebra::Quaternion;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;
    use rand_distr_free::normal;

    /// Box-Muller normal samples, to avoid another dependency for tests.
    mod rand_distr_free {
        use crate::math::real::Real;
        use rand::Rng;
        pub fn normal<R: Rng>(rng: &mut R) -> Real {
            let u1: Real = rng.gen_range(Real::EPSILON..1.0);
            let u2: Real = rng.gen();
            (-2.0 * u1.ln()).sqrt() * (2.0 * crate::math::real::consts::PI * u2).cos()
        }
    }

    /// A wobbling, turning sensor with a gyro bias; returns streams and the truth.
    fn synthetic(n: usize, dt: Real, bias: Vector3<Real>, seed: u64) -> (Vec<Real>, Vec<[Real; 6]>, Vec<[Real; 3]>, Vec<Quaternion<Real>>) {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let g = Vector3::new(0.0, 0.0, 9.80665);
        let m_n = Vector3::new(26.4, 2.7, 39.9);
        let mut q = Quaternion::new(1.0, 0.0, 0.0, 0.0);
        let (mut t, mut imu, mut mag, mut truth) = (vec![], vec![], vec![], vec![]);
        for k in 0..n {
            let tk = k as Real * dt;
            let w = Vector3::new(0.3 * (0.7 * tk).sin(), 0.2 * (0.5 * tk).cos(), 0.25 * (0.13 * tk).sin() + 0.1);
            if k > 0 {
                q = propagate_quat(&q, &w, dt);
            }
            let cnb = dcm_from_quat(&q).transpose();
            let f = -(cnb * g);
            let m = cnb * m_n;
            let noise = |rng: &mut ChaCha8Rng, s: Real| Vector3::new(normal(rng) * s, normal(rng) * s, normal(rng) * s);
            let wg = w + bias + noise(&mut rng, 0.003);
            let fa = f + noise(&mut rng, 0.02);
            let mm = m + noise(&mut rng, 0.1);
            t.push(tk);
            imu.push([wg[0], wg[1], wg[2], fa[0], fa[1], fa[2]]);
            mag.push([mm[0], mm[1], mm[2]]);
            truth.push(q);
        }
        (t, imu, mag, truth)
    }

    /// Settings whose declination turns the synthetic field's magnetic heading into true heading.
    fn settings() -> EkfSettings {
        let mut s = EkfSettings::default();
        s.aiding.declination = (2.7 as Real).atan2(26.4);
        s
    }

    fn rms_angle(out: &[Output], truth: &[Quaternion<Real>], from: usize) -> Real {
        let mut s = 0.0;
        for (o, q) in out[from..].iter().zip(&truth[from..]) {
            let qe = Quaternion::new(o.quat[0], o.quat[1], o.quat[2], o.quat[3]);
            let a = crate::math::rotation::quat_angle_between(&qe, q);
            s += a * a;
        }
        (s / (out.len() - from) as Real).sqrt()
    }

    #[test]
    fn tracks_attitude_and_learns_bias() {
        let bias = Vector3::new(0.01, -0.008, 0.005);
        let (t, imu, mag, truth) = synthetic(30_000, 0.01, bias, 1);
        let mut ekf = Ekf::new(settings()).unwrap();
        let mut out = vec![Output::default(); t.len()];
        let s = Streams { t_imu: &t, imu: &imu, t_mag: &t, mag: &mag, t_gps: &[], gps: &[] };
        run(&mut ekf, &s, &mut out);
        let err = rms_angle(&out, &truth, 10_000);
        assert!(err < (0.5 as Real).to_radians(), "rms {} deg", err.to_degrees());
        let b = out.last().unwrap().gyro_bias;
        assert!((Vector3::from(b) - bias).norm() < 0.002, "bias {b:?}");
        assert!(out.iter().all(|o| o.quat.iter().all(|v| v.is_finite())));
        // Without bias states the filter cannot remove the drift as well.
        let mut s3 = settings();
        s3.noise.gyro_bias = false;
        let mut ekf3 = Ekf::new(s3).unwrap();
        let mut out3 = vec![Output::default(); t.len()];
        run(&mut ekf3, &s, &mut out3);
        assert!(out3.iter().all(|o| o.gyro_bias == [0.0; 3]));
        assert!(rms_angle(&out3, &truth, 10_000) > err);
    }

    #[test]
    fn chunked_run_equals_single_run() {
        let (t, imu, mag, _) = synthetic(5_000, 0.01, Vector3::new(0.01, 0.0, 0.0), 2);
        // Magnetometer at a third of the rate, offset in time.
        let t_mag: Vec<Real> = t.iter().step_by(3).map(|x| x + 0.004).collect();
        let mag3: Vec<[Real; 3]> = mag.iter().step_by(3).copied().collect();
        let gps_t: Vec<Real> = (0..50).map(|k| k as Real).collect();
        let gps: Vec<[Real; 6]> = gps_t.iter().map(|_| [38.0, 46.0, 1350.0, 5.0, 1.0, 0.0]).collect();
        let mut whole = vec![Output::default(); t.len()];
        let mut ekf = Ekf::new(settings()).unwrap();
        run(&mut ekf, &Streams { t_imu: &t, imu: &imu, t_mag: &t_mag, mag: &mag3, t_gps: &gps_t, gps: &gps }, &mut whole);
        let mut ekf = Ekf::new(settings()).unwrap();
        let mut parts = Vec::new();
        let cuts = [0.0, 3.3, 17.0, 17.001, 33.0, 1e9];
        for w in cuts.windows(2) {
            let sel = |ts: &[Real]| -> (usize, usize) {
                (ts.partition_point(|&x| x < w[0]), ts.partition_point(|&x| x < w[1]))
            };
            let (a, b) = sel(&t);
            let (am, bm) = sel(&t_mag);
            let (ag, bg) = sel(&gps_t);
            let mut out = vec![Output::default(); b - a];
            run(&mut ekf, &Streams { t_imu: &t[a..b], imu: &imu[a..b], t_mag: &t_mag[am..bm], mag: &mag3[am..bm], t_gps: &gps_t[ag..bg], gps: &gps[ag..bg] }, &mut out);
            parts.extend(out);
        }
        assert_eq!(parts, whole);
    }

    #[test]
    fn wrapped_heading_innovation_has_no_spikes() {
        // Spinning in yaw through ±180° many times: the estimate must follow without 360° jumps.
        let n = 20_000;
        let dt = 0.01;
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let m_n = Vector3::new(26.4, 2.7, 39.9);
        let g = Vector3::new(0.0, 0.0, 9.80665);
        let (mut t, mut imu, mut mag, mut truth) = (vec![], vec![], vec![], vec![]);
        let mut q = Quaternion::new(1.0, 0.0, 0.0, 0.0);
        let w = Vector3::new(0.0, 0.0, 0.6);
        for k in 0..n {
            if k > 0 {
                q = propagate_quat(&q, &w, dt);
            }
            let cnb = dcm_from_quat(&q).transpose();
            let f = -(cnb * g);
            let m = cnb * m_n;
            t.push(k as Real * dt);
            imu.push([w[0], w[1], w[2] + 0.002 * normal(&mut rng), f[0], f[1], f[2]]);
            mag.push([m[0] + 0.2 * normal(&mut rng), m[1], m[2]]);
            truth.push(q);
        }
        let mut ekf = Ekf::new(settings()).unwrap();
        let mut out = vec![Output::default(); n];
        run(&mut ekf, &Streams { t_imu: &t, imu: &imu, t_mag: &t, mag: &mag, t_gps: &[], gps: &[] }, &mut out);
        let worst = out.iter().zip(&truth).skip(100).map(|(o, q)| wrap_pi(o.euler[2] - euler_from_quat(q).yaw).abs()).fold(0.0, Real::max);
        assert!(worst < (2 as Real).to_radians(), "worst yaw error {} deg", worst.to_degrees());
    }

    /// A random symmetric positive definite covariance.
    fn random_covariance(rng: &mut ChaCha8Rng) -> Matrix6<Real> {
        let a = Matrix6::from_fn(|_, _| normal(rng));
        a * a.transpose() * 1e-3 + Matrix6::identity() * 1e-6
    }

    #[test]
    fn structured_propagation_equals_the_full_products() {
        // The blockwise F P Fᵀ + Q with full 3×3 products, the zeros and ones of Φ, Γ and E
        // multiplied out: the structured form must give the same numbers, bit for bit.
        let full = |p: &Matrix6<Real>, s: &FilterSettings, em: &Matrix3<Real>, j: &Matrix3<Real>, dt: Real| {
            let phi = Matrix3::identity() + j * dt;
            let gam = -em * dt;
            let paa = p.fixed_view::<3, 3>(0, 0).into_owned();
            let pab = p.fixed_view::<3, 3>(0, 3).into_owned();
            let pbb = p.fixed_view::<3, 3>(3, 3).into_owned();
            let top = phi * pab + gam * pbb;
            let q = em * em.transpose() * (s.noise.gyro_noise * s.noise.gyro_noise * dt);
            let paa = (phi * paa + gam * pab.transpose()) * phi.transpose() + top * gam.transpose() + q;
            ((paa + paa.transpose()) * 0.5, top)
        };
        let mut rng = ChaCha8Rng::seed_from_u64(21);
        let s = EkfSettings::default();
        for _ in 0..2000 {
            let e = Euler::new(rng.gen_range(-3.1..3.1), rng.gen_range(-1.5..1.5), rng.gen_range(-3.1..3.1));
            let w = Vector3::new(normal(&mut rng), normal(&mut rng), normal(&mut rng));
            let dt = rng.gen_range(1e-4..0.1);
            let p0 = random_covariance(&mut rng);
            let (em, j, _) = linearisation(&e, &w);
            let (paa, top) = full(&p0, &s, &em, &j, dt);
            let mut p = p0;
            propagate_covariance_linearised(&mut p, &s, &em, &j, dt);
            assert_eq!(p.fixed_view::<3, 3>(0, 0).into_owned(), paa);
            assert_eq!(p.fixed_view::<3, 3>(0, 3).into_owned(), top);
            assert_eq!(p.fixed_view::<3, 3>(3, 0).into_owned(), top.transpose());
        }
    }

    #[test]
    fn invalid_settings_are_refused() {
        let noise = NoiseSettings::default();
        assert!(Ekf::new(EkfSettings { noise: NoiseSettings { tilt_noise: -1.0, ..noise }, ..Default::default() }).is_err());
        assert!(Ekf::new(EkfSettings { noise: NoiseSettings { gyro_noise: Real::NAN, ..noise }, ..Default::default() }).is_err());
        let mut a = EkfSettings::default();
        a.aiding.gravity = 0.0;
        assert!(Ekf::new(a).is_err());
    }
}
