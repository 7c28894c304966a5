//! Attitude kinematics: the Euler-angle rates of the paper's (4) with their Jacobians, and exact
//! strapdown propagation by the exponential map.

use crate::math::real::Real;
use nalgebra::{Matrix3, Quaternion, Vector3};

use crate::math::fmath::{cos, fabs};
use crate::math::rotation::{euler_from_quat, quat_exp, quat_from_euler, Euler, SinCos};

/// Smallest |cos(pitch)| used in the Euler rates: below it (|pitch| within about 0.06° of 90°)
/// the rates and Jacobians are evaluated at this bound and flagged as saturated, so that they
/// stay finite and bounded (about 1000× the body rate) instead of exploding.
pub const MIN_COS_PITCH: Real = 1e-3;

/// Euler rates with the flag saying whether the pitch bound was applied.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct EulerRates {
    pub rates: Vector3<Real>,
    pub saturated: bool,
}

#[inline]
fn safe_cos_pitch(c: Real) -> (Real, bool) {
    if fabs(c) < MIN_COS_PITCH {
        (MIN_COS_PITCH.copysign(c), true)
    } else {
        (c, false)
    }
}

/// The matrix `E(phi, theta)` with `[phi_dot, theta_dot, psi_dot] = E * omega` (the paper's (4)).
pub fn rate_matrix(e: &Euler) -> (Matrix3<Real>, bool) {
    let (em, _, sat) = linearisation(e, &Vector3::zeros());
    (em, sat)
}

/// Euler angle rates (rad/s) for body rates `omega = (p, q, r)` (rad/s, FRD).
pub fn euler_rates(e: &Euler, omega: &Vector3<Real>) -> EulerRates {
    let (m, saturated) = rate_matrix(e);
    EulerRates { rates: m * omega, saturated }
}

/// Jacobian `∂(euler rates)/∂(phi, theta, psi)` at fixed body rates; the yaw column is zero.
pub fn euler_rates_jacobian(e: &Euler, omega: &Vector3<Real>) -> Matrix3<Real> {
    linearisation(e, omega).1
}

/// The rate matrix `E` and the Jacobian of the Euler rates together, sharing their sines and
/// cosines (the estimators need both at every step): `(E, J, saturated)`.
pub fn linearisation(e: &Euler, omega: &Vector3<Real>) -> (Matrix3<Real>, Matrix3<Real>, bool) {
    linearisation_sin_cos(SinCos::of(e.roll), SinCos::of(e.pitch), omega)
}

/// [`linearisation`] from the sines and cosines of roll and pitch.
#[inline]
pub fn linearisation_sin_cos(roll: SinCos, pitch: SinCos, omega: &Vector3<Real>) -> (Matrix3<Real>, Matrix3<Real>, bool) {
    let (sf, cf) = (roll.sin, roll.cos);
    let (ct, sat) = safe_cos_pitch(pitch.cos);
    let st = pitch.sin;
    let (q, r) = (omega[1], omega[2]);
    let a = cf * q - sf * r; // ∂(q sφ + r cφ)/∂φ
    let b = sf * q + cf * r;
    // One division: the rest are products with the secant.
    let sec = 1.0 / ct;
    let tt = st * sec;
    let sec2 = sec * sec;
    let em = Matrix3::new(1.0, sf * tt, cf * tt, 0.0, cf, -sf, 0.0, sf * sec, cf * sec);
    let j = Matrix3::new(a * tt, b * sec2, 0.0, -b, 0.0, 0.0, a * sec, b * st * sec2, 0.0);
    (em, j, sat)
}

/// Whether `pitch` is within the band next to ±90° where the Euler rates are saturated.
#[inline]
pub fn pitch_saturated(pitch: Real) -> bool {
    fabs(cos(pitch)) < MIN_COS_PITCH
}

/// Exact strapdown step: `q ⊗ exp(omega dt / 2)` for a body rate constant over `dt`,
/// renormalised so that the unit norm does not drift over millions of steps.
#[inline]
pub fn propagate_quat(q: &Quaternion<Real>, omega: &Vector3<Real>, dt: Real) -> Quaternion<Real> {
    let q = q * quat_exp(&(omega * dt));
    q * (1.0 / q.norm())
}

/// Exact propagation of Euler angles through the quaternion form: free of the forward-Euler
/// error at high rates and of the singularity at pitch ±90°. Yaw is returned in (−π, π].
pub fn propagate_euler(e: &Euler, omega: &Vector3<Real>, dt: Real) -> Euler {
    euler_from_quat(&propagate_quat(&quat_from_euler(e), omega, dt))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::math::rotation::{quat_angle_between, wrap_pi};
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    #[test]
    fn jacobian_matches_finite_differences() {
        let mut rng = ChaCha8Rng::seed_from_u64(10);
        for _ in 0..1000 {
            let e = Euler::new(rng.gen_range(-3.0..3.0), rng.gen_range(-1.4..1.4), rng.gen_range(-3.0..3.0));
            let w = Vector3::new(rng.gen_range(-2.0..2.0), rng.gen_range(-2.0..2.0), rng.gen_range(-2.0..2.0));
            let j = euler_rates_jacobian(&e, &w);
            let h = 1e-6;
            for k in 0..3 {
                let mut ep = e.as_vector();
                let mut em = e.as_vector();
                ep[k] += h;
                em[k] -= h;
                let d = (euler_rates(&Euler::from_vector(&ep), &w).rates
                    - euler_rates(&Euler::from_vector(&em), &w).rates)
                    / (2.0 * h);
                let scale = 1.0 + d.norm();
                assert!((d - j.column(k)).norm() < 1e-6 * scale, "column {k}: {d} vs {}", j.column(k));
            }
        }
    }

    #[test]
    fn rates_match_quaternion_derivative() {
        // The Euler rates must be the derivative of the Euler angles of q(t) = q0 ⊗ exp(ω t / 2).
        let mut rng = ChaCha8Rng::seed_from_u64(11);
        for _ in 0..500 {
            let e = Euler::new(rng.gen_range(-3.0..3.0), rng.gen_range(-1.4..1.4), rng.gen_range(-3.0..3.0));
            let w = Vector3::new(rng.gen_range(-2.0..2.0), rng.gen_range(-2.0..2.0), rng.gen_range(-2.0..2.0));
            let h = 1e-6;
            let ep = propagate_euler(&e, &w, h);
            let em = propagate_euler(&e, &w, -h);
            let d = Vector3::new(wrap_pi(ep.roll - em.roll), ep.pitch - em.pitch, wrap_pi(ep.yaw - em.yaw)) / (2.0 * h);
            let r = euler_rates(&e, &w);
            assert!(!r.saturated);
            assert!((d - r.rates).norm() < 1e-6 * (1.0 + d.norm()));
        }
    }

    #[test]
    fn safe_next_to_gimbal_lock() {
        let w = Vector3::new(0.3, -0.2, 0.5);
        for &p in &[crate::math::real::consts::FRAC_PI_2, -crate::math::real::consts::FRAC_PI_2, 1.5707963, 1.5707964] {
            let e = Euler::new(0.4, p, 1.0);
            let r = euler_rates(&e, &w);
            assert!(r.saturated);
            assert!(r.rates.iter().all(|v| v.is_finite() && v.abs() < 2e3 * w.norm()));
            let j = euler_rates_jacobian(&e, &w);
            assert!(j.iter().all(|v| v.is_finite()));
            // Exact propagation passes through the singularity without NaN.
            let e2 = propagate_euler(&e, &w, 0.01);
            assert!(e2.roll.is_finite() && e2.pitch.is_finite() && e2.yaw.is_finite());
        }
    }

    #[test]
    fn constant_rotation_matches_closed_form() {
        // 20 rad/s about a fixed axis for 1 s in 100 steps: the closed form is exp(ω T / 2).
        let axis = Vector3::new(1.0, -2.0, 0.5).normalize();
        let w = axis * 20.0;
        let mut q = Quaternion::new(1.0, 0.0, 0.0, 0.0);
        for _ in 0..100 {
            q = propagate_quat(&q, &w, 0.01);
        }
        let exact = quat_exp(&(w * 1.0));
        assert!(quat_angle_between(&q, &exact) < 1e-9);
    }

    #[test]
    fn unit_norm_over_a_million_random_steps() {
        let mut rng = ChaCha8Rng::seed_from_u64(12);
        let mut q = Quaternion::new(1.0, 0.0, 0.0, 0.0);
        for _ in 0..1_000_000 {
            let w = Vector3::new(rng.gen_range(-10.0..10.0), rng.gen_range(-10.0..10.0), rng.gen_range(-10.0..10.0));
            q = propagate_quat(&q, &w, 0.005);
        }
        assert!((q.norm() - 1.0).abs() < 1e-12);
    }
}
