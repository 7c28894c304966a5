//! The Kalman-filter pieces both filter families share: their states are laid out alike
//! (three attitude entries, heading third, then three gyro-bias entries), so one covariance
//! routine serves both.

use crate::math::real::Real;
use nalgebra::{Matrix3, Matrix3x6, Matrix6, Vector3, Vector6};

/// Index of the heading (yaw, or the vertical attitude error) in both families' states.
pub const HEADING: usize = 2;

/// Index of the gyro bias about the body z axis in both families' states.
pub const BIAS_Z: usize = 5;

/// Drops the correlations of the heading and sets its variance: after the heading was set
/// outright it carries no relation to the other states.
pub fn forget_heading(p: &mut Matrix6<Real>, var: Real) {
    forget(p, HEADING, var);
}

/// Drops the correlations of state `i` and sets its variance to `var`.
pub fn forget(p: &mut Matrix6<Real>, i: usize, var: Real) {
    for j in 0..6 {
        p[(i, j)] = 0.0;
        p[(j, i)] = 0.0;
    }
    p[(i, i)] = var;
}

/// The Kalman update of covariance `p` by a three-row measurement `h` with innovation `nu` and
/// noise variance `r` on each row: the state increment, or None when the innovation
/// covariance is singular (`p` then unchanged).
pub fn vector_update(p: &mut Matrix6<Real>, h: &Matrix3x6<Real>, nu: &Vector3<Real>, r: Real) -> Option<Vector6<Real>> {
    let pht = *p * h.transpose();
    let s = h * pht + Matrix3::identity() * r;
    let k = pht * s.try_inverse()?;
    *p -= k * s * k.transpose();
    *p = (*p + p.transpose()) * 0.5;
    Some(k * nu)
}
