//! What a GPS fix does to a filter, for both families: it is screened ([`Aiding::on_gps`]),
//! starts the heading of a filter without a magnetometer, measures the attitude by the GPS
//! acceleration, judges the magnetometer against the course and corrects the heading by the
//! course, or restarts the heading from the course when the magnetometer it came from is
//! refuted. The families differ only in how the attitude is held and corrected
//! ([`GpsAided`]).

use crate::math::real::Real;
use nalgebra::{Matrix3, Vector3};

use crate::aiding::gps::{Aiding, VelocityDelta, TRACK_AS_HEADING_SIGMA};
use crate::aiding::heading_sources::HeadingSources;
use crate::filter::lifecycle::Lifecycle;
use crate::flags;
use crate::math::fmath::{fabs, sqrt};
use crate::math::rotation::wrap_pi;

/// The body x axis has a heading only when it is not (nearly) vertical: `|C_b^n[2, 0]|`, the sine
/// of the pitch, below this.
pub const MAX_VERTICAL_X: Real = 0.95;

/// What the shared GPS handling needs of a filter.
pub trait GpsAided {
    fn aiding(&mut self) -> &mut Aiding;
    fn lifecycle(&self) -> &Lifecycle;
    fn heading_sources(&mut self) -> &mut HeadingSources;
    fn add_flags(&mut self, f: u32);
    /// The current attitude `C_b^n`.
    fn attitude(&mut self) -> Matrix3<Real>;
    /// The heading of the body x axis that the course is compared with, rad.
    fn heading(&mut self) -> Real;
    /// The interval between course fixes to weigh a fix with, s (called once per fix used).
    fn gps_interval(&mut self, t: Real) -> Real;
    /// Sets the heading outright to `yaw` (rad), with the initial heading uncertainty.
    fn set_heading_to(&mut self, yaw: Real);
    /// Replaces the heading's variance (rad²), dropping its correlations.
    fn reset_heading_variance(&mut self, var: Real);
    /// The gated GPS acceleration update; whether it was used.
    fn measure_velocity_delta(&mut self, t: Real, d: &VelocityDelta) -> bool;
    /// The mean variance of the two tilt errors (roll and pitch, or north and east), rad².
    fn tilt_variance(&self) -> Real;
    /// The gated heading update by the course innovation `nu` (rad) of variance `r` (rad²).
    fn measure_course(&mut self, t: Real, nu: Real, r: Real, dt: Real) -> bool;
    /// The receiver's GPS velocity noise, m/s.
    fn course_noise(&self) -> Real;
    /// The extra noise of the GPS acceleration measurement, m/s^2.
    fn accel_meas_noise(&self) -> Real;
}

/// Whether the body x axis of `c_bn` has a heading.
fn has_heading_axis(c_bn: &Matrix3<Real>) -> bool {
    fabs(c_bn[(2, 0)]) < MAX_VERTICAL_X
}

/// How many standard deviations the horizontal acceleration of the GPS over the fix interval of
/// `d` differs in magnitude from the accelerometer's (rotated into NED with the estimate): the
/// along-track and centripetal acceleration a glitch gives that the vehicle did not have. Norms,
/// so that a filter whose heading is wrong (a magnetometer the course has yet to refute) does not
/// take good fixes for glitches; a tilt error shows in the accelerometer's horizontal part as
/// `|f̄| δθ`, so the tilt's variance counts in the test's with the GPS noise.
fn glitch_sigmas<F: GpsAided>(f: &mut F, d: &VelocityDelta) -> Real {
    let fh = Vector3::new(d.f_mean_n[0], d.f_mean_n[1], 0.0);
    // `nu = Δv/Δt − g_n − f̄_n`, and gravity has no horizontal part.
    let gps_h = Vector3::new(d.nu[0], d.nu[1], 0.0) + fh;
    let var = d.variance(f.course_noise(), f.accel_meas_noise()) + d.f_mean_n.norm_squared() * f.tilt_variance();
    fabs(gps_h.norm() - fh.norm()) / sqrt(var)
}

/// One GPS fix stamped `t` (s) with position `lla` (deg, deg, m) and NED velocity `vel_ned` (m/s).
pub fn update_gps<F: GpsAided>(f: &mut F, t: Real, lla: &Vector3<Real>, vel_ned: &Vector3<Real>) {
    let c_nb = f.attitude().transpose();
    let before = *f.aiding();
    let gm = f.aiding().on_gps(t, lla, vel_ned, &c_nb);
    if gm.rejected {
        f.add_flags(flags::GPS_REJECTED);
        return;
    }
    if !f.lifecycle().initialised {
        return;
    }
    let settings = f.aiding().settings;
    // A horizontal acceleration the accelerometer did not see is a glitch the norm tests let
    // through (a speed glitch growing from one fix to the next, a velocity derived from a
    // stepped position): the whole fix is set aside, so that neither the compensation nor the
    // course nor the next fix's velocity change uses it.
    let gate = settings.gps_gate_sigma;
    if gate > 0.0 {
        let far = gm.velocity_delta.is_some_and(|d| glitch_sigmas(f, &d) > gate);
        if far && f.aiding().set_aside(&before, t) {
            f.add_flags(flags::GPS_REJECTED);
            return;
        }
    }
    let dt = f.gps_interval(t);
    if !f.lifecycle().heading_set && settings.gps_starts_heading() {
        // Without a magnetometer heading the GPS starts it: the course exactly for a car, the
        // track within the crab angle for an aircraft, whose GPS acceleration updates then refine
        // it. Waiting for a course that is a heading would leave an aircraft without heading (and
        // without any GPS update) for the whole flight.
        let up = !has_heading_axis(&f.attitude());
        if let Some(c) = f.aiding().latest_course(t).filter(|_| !up) {
            f.set_heading_to(c);
            if !settings.gps_course_is_heading {
                f.reset_heading_variance(TRACK_AS_HEADING_SIGMA * TRACK_AS_HEADING_SIGMA);
            }
        }
        return;
    }
    // The GPS acceleration is compared with the specific force rotated into NED, which takes a
    // heading: none yet, and it would tilt the attitude by the heading's error.
    if let Some(d) = gm.velocity_delta.filter(|_| f.lifecycle().heading_set) {
        let used = f.measure_velocity_delta(t, &d);
        f.add_flags(if used { flags::GPS_ACCEL_USED } else { flags::GPS_ACCEL_GATED });
    }
    let Some(c) = gm.course.filter(|_| has_heading_axis(&f.attitude())) else { return };
    let sd = c.velocity_sigma.unwrap_or_else(|| f.course_noise()) / c.speed;
    let psi = f.heading();
    let refuted = settings.use_mag && f.heading_sources().on_course(t, c.yaw, psi);
    if refuted || !f.lifecycle().heading_set {
        // The heading came from a magnetometer the course now refutes, or from none yet (no
        // magnetometer, or a restart): start it afresh from the course rather than let the gate
        // keep the course out.
        if refuted || !f.heading_sources().mag_usable() {
            f.add_flags(flags::MAG_INCONSISTENT);
        }
        f.set_heading_to(c.yaw);
        return;
    }
    let used = f.measure_course(t, wrap_pi(c.yaw - psi), sd * sd, dt);
    f.add_flags(if used { flags::COURSE_USED } else { flags::COURSE_GATED });
}

#[cfg(test)]
mod tests {
    use crate::math::real::Real;
    use crate::aiding::gps::{AidingSettings, BodyVelocity};
    use crate::driver::Estimator;
    use crate::filter::error_state::eskf::Eskf;
    use crate::filter::error_state::EsSettings;
    use crate::filter::euler::ekf::Ekf;
    use crate::filter::euler::FilterSettings;
    use crate::flags;
    use nalgebra::Vector3;

    /// A level car driving north at 10 m/s without magnetometer, 100 Hz IMU, 1 Hz receiver
    /// velocity; the fix at 10 s says 6 m/s east as well (a glitch whose acceleration norm,
    /// |(0, 6, −g)| − g = 1.7 m/s^2, passes `gps_max_accel_mismatch`). Returns the largest
    /// |roll| and |pitch| (rad) and the flags of the glitch's row.
    fn drive<E: Estimator>(est: &mut E) -> (Real, u32) {
        let g = AidingSettings::default().gravity;
        let lla = Vector3::new(47.4, 8.5, 400.0);
        let (mut worst, mut glitch_flags) = (0.0 as Real, 0);
        for k in 1..=2000 {
            let t = k as Real * 0.01;
            est.update_imu(t, &Vector3::zeros(), &Vector3::new(0.0, 0.0, -g));
            if k % 100 == 0 {
                let east = if k == 1000 { 6.0 } else { 0.0 };
                est.update_gps(t, &lla, &Vector3::new(10.0, east, 0.0));
            }
            let o = est.take_output();
            if k == 1000 {
                glitch_flags = o.flags;
            }
            worst = worst.max(o.euler[0].abs()).max(o.euler[1].abs());
        }
        (worst, glitch_flags)
    }

    fn car(mut a: AidingSettings) -> AidingSettings {
        a.gps_course_is_heading = true;
        a.use_mag = false;
        a.body_velocity = BodyVelocity::Forward;
        a
    }

    #[test]
    fn a_glitch_the_accelerometer_did_not_see_is_set_aside_whole() {
        for screened in [true, false] {
            let gate = if screened { AidingSettings::default().gps_gate_sigma } else { 0.0 };
            let aiding = car(AidingSettings { gps_gate_sigma: gate, ..Default::default() });
            let mut ekf = Ekf::new(FilterSettings { aiding, ..Default::default() }).unwrap();
            let mut eskf = Eskf::new(EsSettings { aiding, ..Default::default() }).unwrap();
            for (name, (worst, fl)) in [("ekf", drive(&mut ekf)), ("eskf", drive(&mut eskf))] {
                let deg = worst.to_degrees();
                if screened {
                    assert!(fl & flags::GPS_REJECTED != 0, "{name}: flags {fl:#x}");
                    assert!(deg < 0.05, "{name}: {deg}°");
                } else {
                    // Without the test the glitch tilts the estimate: the test can fail.
                    assert!(fl & flags::GPS_REJECTED == 0 && deg > 1.0, "{name}: {deg}° flags {fl:#x}");
                }
            }
        }
    }
}
