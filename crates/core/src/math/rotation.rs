//! Rotations between Z-Y-X Euler angles, direction cosine matrices and quaternions.
//!
//! `C_b^n = Rz(psi) Ry(theta) Rx(phi)` maps body (FRD) vectors to navigation (NED) vectors
//! (the paper's (3)); quaternions are Hamilton, scalar first, body-to-navigation, so
//! `v_n = q ⊗ v_b ⊗ q*`.

use crate::math::real::Real;
use crate::math::fmath::{atan2, cos, fabs, floor, sin, sin_cos, sinc_small, sqrt, SMALL_ANGLE, TINY_ANGLE};
use nalgebra::{Matrix3, Quaternion, Vector3};

use crate::math::real::consts::{PI, TAU};

/// Z-Y-X Euler angles in radians: roll `phi` about x, pitch `theta` about y, yaw `psi` about z.
#[derive(Clone, Copy, Debug, PartialEq, Default)]
pub struct Euler {
    pub roll: Real,
    pub pitch: Real,
    pub yaw: Real,
}

impl Euler {
    pub const fn new(roll: Real, pitch: Real, yaw: Real) -> Self {
        Self { roll, pitch, yaw }
    }

    pub fn as_vector(&self) -> Vector3<Real> {
        Vector3::new(self.roll, self.pitch, self.yaw)
    }

    pub fn from_vector(v: &Vector3<Real>) -> Self {
        Self::new(v[0], v[1], v[2])
    }
}

/// Wrap an angle to (−π, π].
#[inline]
pub fn wrap_pi(a: Real) -> Real {
    // Already in range (nearly always): returned as it is, which is what the formula gives,
    // without its floor (a libm call on baseline x86-64).
    if a > -PI && a <= PI {
        return a;
    }
    let w = a - TAU * floor((a + PI) / TAU);
    // floor maps a = π to −π; the half-open interval the project uses is (−π, π].
    if w <= -PI {
        w + TAU
    } else {
        w
    }
}

/// Wrap an angle to [0, 2π), the range in which yaw is reported.
#[inline]
pub fn wrap_2pi(a: Real) -> Real {
    // The formula's own results for the usual cases (floor 0 and −1), without the floor.
    if (0.0..TAU).contains(&a) {
        return a;
    }
    if (-TAU..0.0).contains(&a) {
        let w = a + TAU;
        return if w >= TAU { 0.0 } else { w };
    }
    let w = a - TAU * floor(a / TAU);
    if w >= TAU {
        0.0
    } else {
        w
    }
}

/// The sine and cosine of one angle.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SinCos {
    pub sin: Real,
    pub cos: Real,
}

impl SinCos {
    /// Of the angle `x` (rad).
    #[inline]
    pub fn of(x: Real) -> Self {
        Self { sin: sin(x), cos: cos(x) }
    }

    /// Of the sum of this angle and the one of `d`.
    #[inline]
    pub fn rotated(self, d: SinCos) -> Self {
        Self { sin: self.sin * d.cos + self.cos * d.sin, cos: self.cos * d.cos - self.sin * d.sin }
    }

    /// Of twice this angle.
    #[inline]
    pub fn doubled(self) -> Self {
        Self { sin: 2.0 * self.sin * self.cos, cos: (self.cos - self.sin) * (self.cos + self.sin) }
    }
}

/// `C_b^n` of the paper's (3).
pub fn dcm_from_euler(e: &Euler) -> Matrix3<Real> {
    dcm_from_sin_cos(SinCos::of(e.roll), SinCos::of(e.pitch), SinCos::of(e.yaw))
}

/// `C_b^n` of the paper's (3) from the sines and cosines of roll, pitch and yaw.
#[inline]
pub fn dcm_from_sin_cos(roll: SinCos, pitch: SinCos, yaw: SinCos) -> Matrix3<Real> {
    let (sf, cf) = (roll.sin, roll.cos);
    let (st, ct) = (pitch.sin, pitch.cos);
    let (sp, cp) = (yaw.sin, yaw.cos);
    Matrix3::new(
        ct * cp,
        sf * st * cp - cf * sp,
        cf * st * cp + sf * sp,
        ct * sp,
        sf * st * sp + cf * cp,
        cf * st * sp - sf * cp,
        -st,
        sf * ct,
        cf * ct,
    )
}

/// Euler angles of `C_b^n`; yaw in (−π, π]. Pitch uses atan2 rather than asin so that it stays
/// accurate next to ±90°, where asin loses half the digits.
pub fn euler_from_dcm(c: &Matrix3<Real>) -> Euler {
    euler_from_elements(c[(0, 0)], c[(1, 0)], c[(2, 0)], c[(2, 1)], c[(2, 2)], c[(0, 1)], c[(1, 1)])
}

/// Below this |cos(pitch)| roll and yaw are individually ill conditioned (the elements they are
/// read from are O(cos pitch) while their rounding errors are not), so roll is recovered from the
/// combination `roll ∓ yaw`, which stays well defined at gimbal lock.
const GIMBAL_COS: Real = 1e-4;

fn euler_from_elements(c00: Real, c10: Real, c20: Real, c21: Real, c22: Real, c01: Real, c11: Real) -> Euler {
    let horiz = sqrt(c21 * c21 + c22 * c22);
    let pitch = atan2(-c20, horiz);
    let yaw = atan2(c10, c00);
    let roll = if horiz < GIMBAL_COS {
        // c01 = sφ sθ cψ − cφ sψ and c11 = sφ sθ sψ + cφ cψ are (sin(φ−ψ), cos(φ−ψ)) at
        // pitch +90° and (−sin(φ+ψ), cos(φ+ψ)) at −90°.
        if c20 < 0.0 {
            wrap_pi(atan2(c01, c11) + yaw)
        } else {
            wrap_pi(atan2(-c01, c11) - yaw)
        }
    } else {
        atan2(c21, c22)
    };
    Euler::new(roll, pitch, yaw)
}

/// Body-to-navigation quaternion of Euler angles.
pub fn quat_from_euler(e: &Euler) -> Quaternion<Real> {
    quat_from_half_angles(SinCos::of(0.5 * e.roll), SinCos::of(0.5 * e.pitch), SinCos::of(0.5 * e.yaw))
}

/// Body-to-navigation quaternion from the sines and cosines of half the roll, pitch and yaw.
#[inline]
fn quat_from_half_angles(roll: SinCos, pitch: SinCos, yaw: SinCos) -> Quaternion<Real> {
    let (sf, cf) = (roll.sin, roll.cos);
    let (st, ct) = (pitch.sin, pitch.cos);
    let (sp, cp) = (yaw.sin, yaw.cos);
    Quaternion::new(
        cp * ct * cf + sp * st * sf,
        cp * ct * sf - sp * st * cf,
        cp * st * cf + sp * ct * sf,
        sp * ct * cf - cp * st * sf,
    )
}

/// After this many incremental updates [`EulerTrig`] is evaluated afresh, so that rounding
/// errors cannot accumulate (they stay within a few ulp).
const TRIG_REFRESH: u32 = 128;

/// The sines and cosines of a set of Euler angles and of their halves, kept up to date as the
/// angles change: a small change of an angle rotates its half-angle pair by the change (whose
/// sine and cosine come from a short series, [`sin_cos`]), a large one (or a wrap through ±π)
/// evaluates it afresh. An estimator whose state is Euler angles needs them for its
/// Jacobians, its quaternion and its measurement models several times per sample, after
/// corrections of a fraction of a degree: this takes libm's sine and cosine off that path.
/// The values equal the direct evaluation to a few ulp; the half angles have the signs of
/// [`quat_from_euler`] (angles in (−π, π]).
#[derive(Clone, Copy, Debug)]
pub struct EulerTrig {
    angles: [Real; 3],
    half: [SinCos; 3],
    full: [SinCos; 3],
    updates: u32,
}

impl EulerTrig {
    pub fn new(e: &Euler) -> Self {
        let angles = [e.roll, e.pitch, e.yaw];
        let half = angles.map(|a| SinCos::of(0.5 * a));
        Self { angles, half, full: half.map(SinCos::doubled), updates: 0 }
    }

    /// Brings the values to the angles `e` (rad).
    #[inline]
    pub fn sync(&mut self, e: &Euler) {
        let angles = [e.roll, e.pitch, e.yaw];
        if angles == self.angles {
            return;
        }
        if self.updates >= TRIG_REFRESH {
            *self = Self::new(e);
            return;
        }
        self.updates += 1;
        for i in 0..3 {
            let h = 0.5 * (angles[i] - self.angles[i]);
            if h != 0.0 {
                self.half[i] = if fabs(h) <= SMALL_ANGLE { self.half[i].rotated(sin_cos(h).into()) } else { SinCos::of(0.5 * angles[i]) };
                self.full[i] = self.half[i].doubled();
            }
        }
        self.angles = angles;
    }

    /// Sine and cosine of the roll.
    #[inline]
    pub fn roll(&self) -> SinCos {
        self.full[0]
    }

    /// Sine and cosine of the pitch.
    #[inline]
    pub fn pitch(&self) -> SinCos {
        self.full[1]
    }

    /// Sine and cosine of the yaw.
    #[inline]
    pub fn yaw(&self) -> SinCos {
        self.full[2]
    }

    /// [`quat_from_euler`] of the angles.
    #[inline]
    pub fn quat(&self) -> Quaternion<Real> {
        quat_from_half_angles(self.half[0], self.half[1], self.half[2])
    }

    /// `atan2(y, x)` for a direction whose angle is close to angle `i` (0 roll, 1 pitch, 2 yaw):
    /// that angle plus the small difference, by a series (libm beyond 0.0625 rad). Not wrapped.
    #[inline]
    pub fn atan2_near(&self, i: usize, y: Real, x: Real) -> Real {
        atan2_near(y, x, self.angles[i], self.full[i])
    }

    /// [`dcm_from_euler`] of the angles.
    #[inline]
    pub fn dcm(&self) -> Matrix3<Real> {
        dcm_from_sin_cos(self.full[0], self.full[1], self.full[2])
    }
}

impl From<(Real, Real)> for SinCos {
    /// From `(sin, cos)`, the order of [`sin_cos`].
    #[inline]
    fn from((sin, cos): (Real, Real)) -> Self {
        Self { sin, cos }
    }
}

/// Euler angles of a unit body-to-navigation quaternion; yaw in (−π, π].
pub fn euler_from_quat(q: &Quaternion<Real>) -> Euler {
    let (w, x, y, z) = (q.w, q.i, q.j, q.k);
    euler_from_elements(
        w * w + x * x - y * y - z * z,
        2.0 * (x * y + w * z),
        2.0 * (x * z - w * y),
        2.0 * (y * z + w * x),
        w * w - x * x - y * y + z * z,
        2.0 * (x * y - w * z),
        w * w - x * x + y * y - z * z,
    )
}

/// `atan(r)` for `|r| ≤` [`SMALL_ANGLE`] by its alternating series to `r¹³/13` (to `r⁷/7` below
/// [`TINY_ANGLE`]; the first omitted term is below `2e-17 |r|`).
#[inline]
fn atan_small(r: Real) -> Real {
    let r2 = r * r;
    if fabs(r) <= TINY_ANGLE {
        return r + r * r2 * (-1.0 / 3.0 + r2 * (1.0 / 5.0 + r2 * (-1.0 / 7.0)));
    }
    r + r * r2 * (-1.0 / 3.0 + r2 * (1.0 / 5.0 + r2 * (-1.0 / 7.0 + r2 * (1.0 / 9.0 + r2 * (-1.0 / 11.0 + r2 * (1.0 / 13.0))))))
}

/// `atan2(y, x)` given an angle `a` (with its sine and cosine `sc`, or any positive multiple of
/// them) close to it: `a` plus the angle from `a` to the direction `(x, y)`, by the series of
/// [`atan_small`] when it is below [`SMALL_ANGLE`], libm's `atan2` otherwise. Not wrapped.
#[inline]
pub fn atan2_near(y: Real, x: Real, a: Real, sc: SinCos) -> Real {
    let dy = y * sc.cos - x * sc.sin;
    let dx = x * sc.cos + y * sc.sin;
    if dx > 0.0 && fabs(dy) <= SMALL_ANGLE * dx {
        a + atan_small(dy / dx)
    } else {
        atan2(y, x)
    }
}

/// Below this cos(pitch) [`euler_from_quat_near`] leaves the angles to [`euler_from_quat`], whose
/// roll and yaw need its special handling next to gimbal lock.
const NEAR_GIMBAL_COS: Real = 1e-2;

/// [`euler_from_quat`] of a unit quaternion `q` close to the attitude whose sines and cosines
/// `trig` holds (the attitude one propagation step earlier): each angle is the previous one
/// plus the small change, whose arctangent is a series, so no libm call is needed. Equal to
/// [`euler_from_quat`] to rounding (both are `atan2` of the same elements); yaw in (−π, π].
pub fn euler_from_quat_near(q: &Quaternion<Real>, trig: &EulerTrig) -> Euler {
    let (w, x, y, z) = (q.w, q.i, q.j, q.k);
    let (c00, c10, c20) = (w * w + x * x - y * y - z * z, 2.0 * (x * y + w * z), 2.0 * (x * z - w * y));
    let (c21, c22) = (2.0 * (y * z + w * x), w * w - x * x - y * y + z * z);
    let near = |i: usize, y: Real, x: Real| trig.atan2_near(i, y, x);
    euler_near_from_elements([c00, c10, c20, c21, c22], near).unwrap_or_else(|| euler_from_quat(q))
}

/// The Euler angles of one attitude with the directions they were read from, as a reference
/// for [`euler_from_dcm_near`] at the next, nearby attitude.
#[derive(Clone, Copy, Debug)]
pub struct EulerReference {
    /// Roll, pitch, yaw (rad) and the direction `(cos, sin)` of each, at any positive scale.
    angles: [(Real, SinCos); 3],
}

impl Default for EulerReference {
    /// Level, heading north.
    fn default() -> Self {
        Self { angles: [(0.0, SinCos { sin: 0.0, cos: 1.0 }); 3] }
    }
}

/// [`euler_from_dcm`] of `C_b^n` close to the attitude of `reference` (updated to this one), as
/// [`euler_from_quat_near`]; the reference needs no sines and cosines: the DCM elements
/// themselves are the directions of the angles.
pub fn euler_from_dcm_near(c: &Matrix3<Real>, reference: &mut EulerReference) -> Euler {
    let (c00, c10, c20, c21, c22) = (c[(0, 0)], c[(1, 0)], c[(2, 0)], c[(2, 1)], c[(2, 2)]);
    let refs = reference.angles;
    let near = |i: usize, y: Real, x: Real| atan2_near(y, x, refs[i].0, refs[i].1);
    let e = euler_near_from_elements([c00, c10, c20, c21, c22], near).unwrap_or_else(|| euler_from_dcm(c));
    let horiz = sqrt(c21 * c21 + c22 * c22);
    let dir = |sin: Real, cos: Real| SinCos { sin, cos };
    reference.angles = [(e.roll, dir(c21, c22)), (e.pitch, dir(-c20, horiz)), (e.yaw, dir(c10, c00))];
    e
}

/// The angles from the DCM elements `C₀₀, C₁₀, C₂₀, C₂₁, C₂₂` by `near(i, y, x)` (the atan2
/// of angle `i` relative to a reference), or `None` next to gimbal lock.
#[inline]
fn euler_near_from_elements([c00, c10, c20, c21, c22]: [Real; 5], near: impl Fn(usize, Real, Real) -> Real) -> Option<Euler> {
    let horiz = sqrt(c21 * c21 + c22 * c22);
    if horiz < NEAR_GIMBAL_COS {
        return None;
    }
    Some(Euler::new(wrap_pi(near(0, c21, c22)), near(1, -c20, horiz), wrap_pi(near(2, c10, c00))))
}

/// `C_b^n` of a unit body-to-navigation quaternion.
pub fn dcm_from_quat(q: &Quaternion<Real>) -> Matrix3<Real> {
    let (w, x, y, z) = (q.w, q.i, q.j, q.k);
    Matrix3::new(
        w * w + x * x - y * y - z * z,
        2.0 * (x * y - w * z),
        2.0 * (x * z + w * y),
        2.0 * (x * y + w * z),
        w * w - x * x + y * y - z * z,
        2.0 * (y * z - w * x),
        2.0 * (x * z - w * y),
        2.0 * (y * z + w * x),
        w * w - x * x - y * y + z * z,
    )
}

/// Unit quaternion of a rotation matrix (Shepperd's method: the largest diagonal term picks the
/// division that is well conditioned). The sign is chosen with a non-negative scalar part.
pub fn quat_from_dcm(c: &Matrix3<Real>) -> Quaternion<Real> {
    let tr = c[(0, 0)] + c[(1, 1)] + c[(2, 2)];
    let q = if tr >= c[(0, 0)] && tr >= c[(1, 1)] && tr >= c[(2, 2)] {
        let s = 2.0 * sqrt(1.0 + tr);
        Quaternion::new(
            0.25 * s,
            (c[(2, 1)] - c[(1, 2)]) / s,
            (c[(0, 2)] - c[(2, 0)]) / s,
            (c[(1, 0)] - c[(0, 1)]) / s,
        )
    } else if c[(0, 0)] >= c[(1, 1)] && c[(0, 0)] >= c[(2, 2)] {
        let s = 2.0 * sqrt(1.0 + c[(0, 0)] - c[(1, 1)] - c[(2, 2)]);
        Quaternion::new(
            (c[(2, 1)] - c[(1, 2)]) / s,
            0.25 * s,
            (c[(0, 1)] + c[(1, 0)]) / s,
            (c[(0, 2)] + c[(2, 0)]) / s,
        )
    } else if c[(1, 1)] >= c[(2, 2)] {
        let s = 2.0 * sqrt(1.0 - c[(0, 0)] + c[(1, 1)] - c[(2, 2)]);
        Quaternion::new(
            (c[(0, 2)] - c[(2, 0)]) / s,
            (c[(0, 1)] + c[(1, 0)]) / s,
            0.25 * s,
            (c[(1, 2)] + c[(2, 1)]) / s,
        )
    } else {
        let s = 2.0 * sqrt(1.0 - c[(0, 0)] - c[(1, 1)] + c[(2, 2)]);
        Quaternion::new(
            (c[(1, 0)] - c[(0, 1)]) / s,
            (c[(0, 2)] + c[(2, 0)]) / s,
            (c[(1, 2)] + c[(2, 1)]) / s,
            0.25 * s,
        )
    };
    let q = q / q.norm();
    if q.w < 0.0 {
        -q
    } else {
        q
    }
}

/// Rotation angle (rad, in [0, π]) between two unit quaternions: `2 acos|<q1, q2>|`, computed
/// through atan2 so that small angles keep their digits.
pub fn quat_angle_between(q1: &Quaternion<Real>, q2: &Quaternion<Real>) -> Real {
    let d = q1.conjugate() * q2;
    let v = sqrt(d.i * d.i + d.j * d.j + d.k * d.k);
    2.0 * atan2(v, fabs(d.w))
}

/// Quaternion of the rotation vector `phi` (rad): `exp(phi/2)`. Exact for any angle; the
/// series branch (angles up to 0.125 rad) keeps full precision for tiny rotations.
#[inline]
pub fn quat_exp(phi: &Vector3<Real>) -> Quaternion<Real> {
    let a = sqrt(phi.norm_squared());
    let h = 0.5 * a;
    let (s, c) = if h <= SMALL_ANGLE {
        // The series of sin(a/2)/a and cos(a/2): no libm call for the rotation of one sample.
        (0.5 * sinc_small(h), sin_cos(h).1)
    } else {
        (sin(h) / a, cos(h))
    };
    Quaternion::new(c, s * phi[0], s * phi[1], s * phi[2])
}

/// Rotation vector (rad) of a unit quaternion: the inverse of [`quat_exp`], angle in [0, π].
pub fn quat_log(q: &Quaternion<Real>) -> Vector3<Real> {
    let q = if q.w < 0.0 { -*q } else { *q };
    let v = Vector3::new(q.i, q.j, q.k);
    let s = v.norm();
    if s < 1e-12 {
        return 2.0 * v / q.w;
    }
    let angle = 2.0 * atan2(s, q.w);
    v * (angle / s)
}

/// Skew-symmetric matrix of `v`: `skew(v) * u = v × u`.
#[inline]
pub fn skew(v: &Vector3<Real>) -> Matrix3<Real> {
    Matrix3::new(0.0, -v[2], v[1], v[2], 0.0, -v[0], -v[1], v[0], 0.0)
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    fn dcm_dist(a: &Matrix3<Real>, b: &Matrix3<Real>) -> Real {
        (a - b).abs().max()
    }

    fn random_euler(rng: &mut ChaCha8Rng) -> Euler {
        Euler::new(
            rng.gen_range(-PI..PI),
            rng.gen_range(-PI / 2.0..PI / 2.0),
            rng.gen_range(-PI..PI),
        )
    }

    #[test]
    fn dcm_matches_elementary_rotations() {
        // C_b^n = Rz(psi) Ry(theta) Rx(phi), built independently from elementary matrices.
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        for _ in 0..100 {
            let e = random_euler(&mut rng);
            let rx = Matrix3::new(1.0, 0.0, 0.0, 0.0, cos(e.roll), -sin(e.roll), 0.0, sin(e.roll), cos(e.roll));
            let ry = Matrix3::new(cos(e.pitch), 0.0, sin(e.pitch), 0.0, 1.0, 0.0, -sin(e.pitch), 0.0, cos(e.pitch));
            let rz = Matrix3::new(cos(e.yaw), -sin(e.yaw), 0.0, sin(e.yaw), cos(e.yaw), 0.0, 0.0, 0.0, 1.0);
            assert!(dcm_dist(&(rz * ry * rx), &dcm_from_euler(&e)) < 1e-15);
        }
    }

    #[test]
    fn round_trips_over_random_attitudes() {
        let mut rng = ChaCha8Rng::seed_from_u64(2);
        for _ in 0..10_000 {
            let e = random_euler(&mut rng);
            let c = dcm_from_euler(&e);
            let q = quat_from_euler(&e);
            assert!(dcm_dist(&dcm_from_quat(&q), &c) < 1e-12);
            let e2 = euler_from_dcm(&c);
            let e3 = euler_from_quat(&q);
            assert!((e2.pitch - e.pitch).abs() < 1e-12);
            assert!((e3.pitch - e.pitch).abs() < 1e-12);
            // Next to ±90° only roll ∓ yaw is defined: that case has its own test below.
            if e.pitch.abs() < 1.55 {
                for r in [e2, e3] {
                    assert!(wrap_pi(r.roll - e.roll).abs() < 1e-12, "{e:?} {r:?}");
                    assert!(wrap_pi(r.yaw - e.yaw).abs() < 1e-12);
                }
            }
            let q2 = quat_from_dcm(&c);
            assert!(quat_angle_between(&q, &q2) < 1e-12);
        }
    }

    #[test]
    fn round_trips_next_to_gimbal_lock() {
        // Within 1e-6 rad of ±90° roll and yaw are individually ill conditioned (only their
        // sum or difference is defined), so the round trip is checked on the rotation itself
        // and on pitch.
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        for i in 0..10_000 {
            let sign = if i % 2 == 0 { 1.0 } else { -1.0 };
            let pitch = sign * (PI / 2.0 - rng.gen_range(0.0..1e-6));
            let e = Euler::new(rng.gen_range(-PI..PI), pitch, rng.gen_range(-PI..PI));
            let c = dcm_from_euler(&e);
            let e2 = euler_from_dcm(&c);
            assert!((e2.pitch - e.pitch).abs() < 1e-12);
            assert!(dcm_dist(&dcm_from_euler(&e2), &c) < 1e-12);
            let q = quat_from_euler(&e);
            let e3 = euler_from_quat(&q);
            assert!((e3.pitch - e.pitch).abs() < 1e-12);
            assert!(quat_angle_between(&quat_from_euler(&e3), &q) < 1e-12);
            assert!(quat_angle_between(&quat_from_dcm(&c), &q) < 1e-12);
        }
    }

    #[test]
    fn trig_cache_follows_small_and_large_changes() {
        // A random walk of the angles in steps from 1e-9 rad to 0.5 rad (series and libm
        // branches), wrapped like the filter's state, over many refresh periods.
        let mut rng = ChaCha8Rng::seed_from_u64(6);
        let mut e = random_euler(&mut rng);
        let mut trig = EulerTrig::new(&e);
        for _ in 0..20_000 {
            let step = (10 as Real).powi(-rng.gen_range(0..10)) * 0.5;
            e = Euler::new(
                wrap_pi(e.roll + rng.gen_range(-step..step)),
                (e.pitch + rng.gen_range(-step..step)).clamp(-1.5, 1.5),
                wrap_pi(e.yaw + rng.gen_range(-step..step)),
            );
            trig.sync(&e);
            for (sc, a) in [(trig.roll(), e.roll), (trig.pitch(), e.pitch), (trig.yaw(), e.yaw)] {
                assert!((sc.sin - a.sin()).abs() < 1e-14 && (sc.cos - a.cos()).abs() < 1e-14, "{a}: {sc:?}");
            }
            // Same quaternion, sign included, and the same DCM as the direct functions.
            let (q, q_direct) = (trig.quat(), quat_from_euler(&e));
            assert!((q.coords - q_direct.coords).norm() < 1e-14, "{q:?} vs {q_direct:?}");
            assert!(dcm_dist(&trig.dcm(), &dcm_from_euler(&e)) < 1e-14);
        }
    }

    #[test]
    fn euler_near_a_previous_attitude_equals_the_direct_angles() {
        let mut rng = ChaCha8Rng::seed_from_u64(7);
        for i in 0..20_000 {
            // Steps from tiny to large (the fallback), at all attitudes including next to ±90°.
            let mut e = random_euler(&mut rng);
            if i % 10 == 0 {
                e.pitch = (PI / 2.0 - rng.gen_range(0.0..0.02)).copysign(e.pitch);
            }
            let trig = EulerTrig::new(&e);
            let scale = [1e-8, 1e-4, 0.01, 0.05, 0.3][i % 5];
            let phi = Vector3::new(rng.gen_range(-1.0..1.0), rng.gen_range(-1.0..1.0), rng.gen_range(-1.0..1.0)) * scale;
            let q = trig.quat() * quat_exp(&phi);
            let (near, direct) = (euler_from_quat_near(&q, &trig), euler_from_quat(&q));
            assert!((near.pitch - direct.pitch).abs() < 1e-14, "{near:?} vs {direct:?}");
            // As good a rotation as the direct angles (which lose digits right next to ±90°).
            let err = |e: &Euler| quat_angle_between(&quat_from_euler(e), &q);
            assert!(err(&near) < 1e-12 + err(&direct), "{e:?}: {near:?} vs {direct:?}");
            if direct.pitch.abs() < 1.5 {
                assert!(wrap_pi(near.roll - direct.roll).abs() < 1e-14 && wrap_pi(near.yaw - direct.yaw).abs() < 1e-14, "{near:?} vs {direct:?}");
            }
            assert!(near.roll > -PI && near.roll <= PI && near.yaw > -PI && near.yaw <= PI);
            // The DCM form gives the same angles.
            let mut reference = EulerReference::default();
            euler_from_dcm_near(&dcm_from_quat(&trig.quat()), &mut reference);
            let from_dcm = euler_from_dcm_near(&dcm_from_quat(&q), &mut reference);
            assert!((from_dcm.as_vector() - near.as_vector()).abs().max() < 1e-14 || direct.pitch.abs() >= 1.5, "{from_dcm:?} vs {near:?}");
        }
    }

    #[test]
    fn quaternion_rotates_like_dcm() {
        let mut rng = ChaCha8Rng::seed_from_u64(4);
        for _ in 0..100 {
            let e = random_euler(&mut rng);
            let q = quat_from_euler(&e);
            let v = Vector3::new(rng.gen(), rng.gen(), rng.gen());
            let vq = q * Quaternion::new(0.0, v[0], v[1], v[2]) * q.conjugate();
            let vc = dcm_from_euler(&e) * v;
            assert!((Vector3::new(vq.i, vq.j, vq.k) - vc).norm() < 1e-14);
        }
    }

    #[test]
    fn wrapping() {
        assert_eq!(wrap_pi(PI), PI);
        assert_eq!(wrap_pi(-PI), PI);
        assert!((wrap_pi(3.0 * PI / 2.0) + PI / 2.0).abs() < 1e-15);
        assert!((wrap_2pi(-0.1) - (TAU - 0.1)).abs() < 1e-15);
        assert_eq!(wrap_2pi(TAU), 0.0);
        for k in -50..50 {
            let a = 0.3 + k as Real * TAU;
            assert!((wrap_pi(a) - 0.3).abs() < 1e-12);
            assert!((wrap_2pi(a) - 0.3).abs() < 1e-12);
        }
    }

    #[test]
    fn exp_log_inverse() {
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        for _ in 0..1000 {
            // Norms below π, where the logarithm's principal branch is the identity.
            let scale = [1e-9, 1e-5, 1e-3, 1.0, 1.8][rng.gen_range(0..5)];
            let v = Vector3::new(rng.gen_range(-1.0..1.0), rng.gen_range(-1.0..1.0), rng.gen_range(-1.0..1.0)) * scale;
            let q = quat_exp(&v);
            assert!((q.norm() - 1.0).abs() < 1e-15);
            assert!((quat_log(&q) - v).norm() <= 1e-14 * (1.0 + v.norm()));
        }
    }
}
