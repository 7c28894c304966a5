//! Measurement models of docs/theory.md: roll and pitch from gravity, tilt-compensated
//! magnetic heading (6)-(7), GPS course over ground, and the kinematic acceleration that GPS
//! aiding removes from the accelerometer.

use crate::math::real::Real;
use nalgebra::Vector3;

use crate::math::fmath::{atan2, sqrt};
use crate::math::rotation::{wrap_2pi, wrap_pi, EulerTrig, SinCos};

/// Roll and pitch (rad) of the specific force `f` (m/s^2, FRD) when it is gravity alone:
/// `phi = atan2(−f_y, −f_z)`, `theta = atan2(f_x, sqrt(f_y² + f_z²))`.
#[inline]
pub fn tilt_from_accel(f: &Vector3<Real>) -> (Real, Real) {
    (atan2(-f[1], -f[2]), atan2(f[0], sqrt(f[1] * f[1] + f[2] * f[2])))
}

/// [`tilt_from_accel`] when roll and pitch are close to those of `trig` (the current estimate):
/// the same angles to rounding, without libm's `atan2` ([`EulerTrig::atan2_near`]).
#[inline]
pub fn tilt_from_accel_near(f: &Vector3<Real>, trig: &EulerTrig) -> (Real, Real) {
    (wrap_pi(trig.atan2_near(0, -f[1], -f[2])), trig.atan2_near(1, f[0], sqrt(f[1] * f[1] + f[2] * f[2])))
}

/// The magnetic field projected on the local horizontal plane, `(M_h_x, M_h_y)` of (6).
#[inline]
pub fn horizontal_field(m: &Vector3<Real>, roll: Real, pitch: Real) -> (Real, Real) {
    horizontal_field_sin_cos(m, SinCos::of(roll), SinCos::of(pitch))
}

/// [`horizontal_field`] from the sines and cosines of roll and pitch.
#[inline]
pub fn horizontal_field_sin_cos(m: &Vector3<Real>, roll: SinCos, pitch: SinCos) -> (Real, Real) {
    let (sf, cf) = (roll.sin, roll.cos);
    let (st, ct) = (pitch.sin, pitch.cos);
    (ct * m[0] + st * sf * m[1] + cf * st * m[2], cf * m[1] - sf * m[2])
}

/// Smallest horizontal part of the magnetic field, as a fraction of its norm, that carries a
/// heading. Below it (a zero reading, a field along gravity, a dip beyond 88.9°) a tilt error of
/// 1° alone moves the heading by 40° or more, and a zero field gives `atan2(0, 0)`: north.
pub const MIN_HORIZONTAL_FIELD: Real = 0.02;

/// Whether a field with horizontal components `(hx, hy)` and squared norm `norm_sq` carries a
/// heading ([`MIN_HORIZONTAL_FIELD`]).
#[inline]
pub fn has_heading(hx: Real, hy: Real, norm_sq: Real) -> bool {
    hx * hx + hy * hy > MIN_HORIZONTAL_FIELD * MIN_HORIZONTAL_FIELD * norm_sq
}

/// Tilt-compensated magnetic heading (rad, [0, 2π)): `atan2(−M_h_y, M_h_x)` of (6)-(7).
#[inline]
pub fn magnetic_heading(m: &Vector3<Real>, roll: Real, pitch: Real) -> Real {
    magnetic_heading_sin_cos(m, SinCos::of(roll), SinCos::of(pitch))
}

/// [`magnetic_heading`] from the sines and cosines of roll and pitch.
#[inline]
pub fn magnetic_heading_sin_cos(m: &Vector3<Real>, roll: SinCos, pitch: SinCos) -> Real {
    let (hx, hy) = horizontal_field_sin_cos(m, roll, pitch);
    wrap_2pi(atan2(-hy, hx))
}

/// GPS course over ground (rad, [0, 2π)) of the NED velocity, or `None` below `min_speed` (m/s),
/// where the direction of a noisy small velocity means nothing.
#[inline]
pub fn gps_course(v_ned: &Vector3<Real>, min_speed: Real) -> Option<Real> {
    let speed = sqrt(v_ned[0] * v_ned[0] + v_ned[1] * v_ned[1]);
    if speed >= min_speed && speed > 0.0 {
        Some(wrap_2pi(atan2(v_ned[1], v_ned[0])))
    } else {
        None
    }
}

/// Kinematic acceleration in the body frame (m/s^2): `a_b = ω × v_b + a_t v̂_b`, the transport
/// term of a body velocity `v_b` (m/s) held constant in body axes (a car without side slip, an
/// aircraft in a steady turn) plus the along-track acceleration `a_t` (m/s^2). The accelerometer
/// measures `f = a_b − g_b`, so `f − a_b` is gravity alone.
#[inline]
pub fn kinematic_accel(omega: &Vector3<Real>, v_b: &Vector3<Real>, along_track: Real) -> Vector3<Real> {
    let speed = v_b.norm();
    let mut a = omega.cross(v_b);
    if speed > 1e-6 {
        a += v_b * (along_track / speed);
    }
    a
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::math::rotation::{dcm_from_euler, Euler};
    use crate::math::real::consts::PI;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    /// The paper's piecewise heading (7), written independently of the atan2 form.
    fn heading_piecewise_deg(hx: Real, hy: Real) -> Real {
        let deg = 180.0 / PI;
        if hx == 0.0 {
            if hy < 0.0 {
                90.0
            } else {
                270.0
            }
        } else if hx < 0.0 {
            180.0 - (hy / hx).atan() * deg
        } else if hy <= 0.0 {
            -(hy / hx).atan() * deg
        } else {
            360.0 - (hy / hx).atan() * deg
        }
    }

    #[test]
    fn piecewise_heading_equals_atan2_on_a_grid() {
        let mut n = 0;
        for i in 0..=72 {
            for j in -12..=12 {
                // Field directions on a grid of azimuths and elevations, plus attitudes.
                let az = i as Real * 5.0 * PI / 180.0;
                let el = j as Real * 7.0 * PI / 180.0;
                let m_dir = Vector3::new(el.cos() * az.cos(), el.cos() * az.sin(), el.sin());
                for &(roll, pitch) in &[(0.0, 0.0), (0.3, -0.2), (-0.5, 0.4)] {
                    let (hx, hy) = horizontal_field(&m_dir, roll, pitch);
                    let a = magnetic_heading(&m_dir, roll, pitch) * 180.0 / PI;
                    let b = heading_piecewise_deg(hx, hy);
                    let d = (a - b).rem_euclid(360.0);
                    assert!(d.min(360.0 - d) < 1e-9, "hx={hx} hy={hy}: {a} vs {b}");
                    n += 1;
                }
            }
        }
        assert!(n > 5000);
        // The exact axes, where the piecewise form has its special cases.
        for &(hx, hy) in &[(0.0, -1.0), (0.0, 1.0), (1.0, 0.0), (-1.0, 0.0)] {
            let a = wrap_2pi(atan2(-hy, hx)) * 180.0 / PI;
            assert!((a - heading_piecewise_deg(hx, hy)).abs() < 1e-12);
        }
    }

    #[test]
    fn heading_and_tilt_recover_true_attitude() {
        // A field and gravity rotated into the body by a known attitude give that attitude back.
        let mut rng = ChaCha8Rng::seed_from_u64(20);
        let m_n = Vector3::new(26.4, 2.7, 39.9);
        let g_n = Vector3::new(0.0, 0.0, 9.8);
        for _ in 0..1000 {
            let e = Euler::new(rng.gen_range(-1.2..1.2), rng.gen_range(-1.2..1.2), rng.gen_range(-PI..PI));
            let cnb = dcm_from_euler(&e).transpose();
            let f = -(cnb * g_n);
            let (roll, pitch) = tilt_from_accel(&f);
            assert!((roll - e.roll).abs() < 1e-12 && (pitch - e.pitch).abs() < 1e-12);
            let psi = magnetic_heading(&(cnb * m_n), roll, pitch);
            let expected = wrap_2pi(e.yaw - atan2(m_n[1], m_n[0]));
            let d = wrap_2pi(psi - expected);
            assert!(d.min(2.0 * PI - d) < 1e-10);
        }
    }

    #[test]
    fn tilt_near_a_reference_equals_the_direct_tilt() {
        let mut rng = ChaCha8Rng::seed_from_u64(21);
        for i in 0..20_000 {
            let e = Euler::new(rng.gen_range(-PI..PI), rng.gen_range(-1.5..1.5), rng.gen_range(-PI..PI));
            let f = -(dcm_from_euler(&e).transpose() * Vector3::new(0.0, 0.0, 9.8)) * rng.gen_range(0.8..1.2);
            // References from a hair to far away (the libm fallback).
            let d = [1e-9, 1e-3, 0.05, 0.5][i % 4];
            let reference = Euler::new(wrap_pi(e.roll + rng.gen_range(-d..d)), (e.pitch + rng.gen_range(-d..d)).clamp(-1.55, 1.55), e.yaw);
            let (near, direct) = (tilt_from_accel_near(&f, &EulerTrig::new(&reference)), tilt_from_accel(&f));
            assert!(wrap_pi(near.0 - direct.0).abs() < 1e-14 && (near.1 - direct.1).abs() < 1e-14, "{near:?} vs {direct:?}");
            assert!(near.0 > -PI && near.0 <= PI);
        }
    }

    #[test]
    fn course_needs_speed() {
        assert!(gps_course(&Vector3::new(0.5, 0.5, 0.0), 2.0).is_none());
        let c = gps_course(&Vector3::new(-3.0, -3.0, 1.0), 2.0).unwrap();
        assert!((c - 1.25 * PI).abs() < 1e-12);
    }

    #[test]
    fn kinematic_accel_of_a_turning_car() {
        // 20 m/s forward, yawing right at 0.3 rad/s: centripetal 6 m/s^2 to the right (+y).
        let a = kinematic_accel(&Vector3::new(0.0, 0.0, 0.3), &Vector3::new(20.0, 0.0, 0.0), 1.5);
        assert!((a - Vector3::new(1.5, 6.0, 0.0)).norm() < 1e-12);
    }
}
