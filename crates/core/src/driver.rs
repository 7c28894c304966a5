//! Running an estimator over multi-rate streams: the interface every estimator implements and
//! the time-ordered merge of IMU, magnetometer and GPS samples.
//!
//! Order of events: for each IMU sample `k` at `t_k`, first the magnetometer and GPS samples with
//! `t < t_k` (oldest first, magnetometer before GPS at equal times), then IMU sample `k`, then
//! the magnetometer and GPS samples stamped exactly `t_k`, then the output row `k`. Feeding the
//! same samples in consecutive chunks therefore gives exactly the result of one call.

use crate::math::real::Real;
use nalgebra::{Quaternion, Vector3};

/// One output row (C layout: the C interface hands it out as it is).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
#[repr(C)]
pub struct Output {
    /// Body-to-NED attitude, scalar first.
    pub quat: [Real; 4],
    /// Roll, pitch, yaw (rad); yaw in (−π, π].
    pub euler: [Real; 3],
    /// Gyroscope bias estimate (rad/s, body).
    pub gyro_bias: [Real; 3],
    /// One-sigma uncertainty of roll, pitch, yaw (rad) as the estimator sees it.
    pub sigma: [Real; 3],
    /// [`crate::flags`] bits.
    pub flags: u32,
}

/// What the driver needs from an attitude estimator. Samples arrive in time order.
pub trait Estimator {
    /// Gyroscope `omega` (rad/s) averaged over `(t_prev, t]` and specific force (m/s^2).
    fn update_imu(&mut self, t: Real, gyro: &Vector3<Real>, accel: &Vector3<Real>);
    /// Magnetic field, body frame, any consistent unit.
    fn update_mag(&mut self, t: Real, mag: &Vector3<Real>);
    /// GPS fix: latitude (deg), longitude (deg), altitude (m), NED velocity (m/s).
    fn update_gps(&mut self, t: Real, lla: &Vector3<Real>, vel_ned: &Vector3<Real>);
    /// The current estimate, with the flags gathered since the last call, which clears them.
    fn take_output(&mut self) -> Output;
}

/// Output attitude as a quaternion (for tests and bindings).
pub fn output_quat(o: &Output) -> Quaternion<Real> {
    Quaternion::new(o.quat[0], o.quat[1], o.quat[2], o.quat[3])
}

/// Input streams as borrowed rows. `imu` rows are gyro xyz then accel xyz; `gps` rows are
/// lat, lon, alt, vel N, E, D.
#[derive(Clone, Copy, Debug)]
pub struct Streams<'a> {
    pub t_imu: &'a [Real],
    pub imu: &'a [[Real; 6]],
    pub t_mag: &'a [Real],
    pub mag: &'a [[Real; 3]],
    pub t_gps: &'a [Real],
    pub gps: &'a [[Real; 6]],
}

/// Runs `est` over the streams, writing one output row per IMU sample into `out`
/// (`out.len()` must equal `t_imu.len()`). Returns the number of rows written.
pub fn run<E: Estimator>(est: &mut E, s: &Streams<'_>, out: &mut [Output]) -> usize {
    assert_eq!(out.len(), s.t_imu.len());
    let mut rows = out.iter_mut();
    run_with(est, s, |o| {
        if let Some(r) = rows.next() {
            *r = o;
        }
    })
}

/// As [`run`], handing the output rows in order to `sink` instead of storing them (a caller
/// that keeps them in its own layout saves a copy). Returns the number of rows.
pub fn run_with<E: Estimator>(est: &mut E, s: &Streams<'_>, mut sink: impl FnMut(Output)) -> usize {
    assert_eq!(s.t_imu.len(), s.imu.len());
    assert_eq!(s.t_mag.len(), s.mag.len());
    assert_eq!(s.t_gps.len(), s.gps.len());
    let (mut im, mut ig) = (0usize, 0usize);
    let aux_until = |est: &mut E, t: Real, inclusive: bool, im: &mut usize, ig: &mut usize| loop {
        let due = |x: Real| if inclusive { x <= t } else { x < t };
        let mag_due = *im < s.t_mag.len() && due(s.t_mag[*im]);
        let gps_due = *ig < s.t_gps.len() && due(s.t_gps[*ig]);
        if mag_due && !(gps_due && s.t_gps[*ig] < s.t_mag[*im]) {
            est.update_mag(s.t_mag[*im], &Vector3::from(s.mag[*im]));
            *im += 1;
        } else if gps_due {
            let g = &s.gps[*ig];
            est.update_gps(s.t_gps[*ig], &Vector3::new(g[0], g[1], g[2]), &Vector3::new(g[3], g[4], g[5]));
            *ig += 1;
        } else {
            break;
        }
    };
    for (&t, row) in s.t_imu.iter().zip(s.imu.iter()) {
        aux_until(est, t, false, &mut im, &mut ig);
        est.update_imu(t, &Vector3::new(row[0], row[1], row[2]), &Vector3::new(row[3], row[4], row[5]));
        aux_until(est, t, true, &mut im, &mut ig);
        sink(est.take_output());
    }
    aux_until(est, Real::INFINITY, true, &mut im, &mut ig);
    s.t_imu.len()
}
