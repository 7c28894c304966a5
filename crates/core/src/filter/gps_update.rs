//! What a GPS fix does to a filter, for both families: it is screened ([`Aiding::on_gps`]),
//! starts the heading of a filter without a magnetometer, measures the attitude by the GPS
//! acceleration, judges the magnetometer against the course and corrects the heading by the
//! course, or restarts the heading from the course when the magnetometer it came from is
//! refuted. The families differ only in how the attitude is held and corrected
//! ([`GpsAided`]).

use nalgebra::{Matrix3, Vector3};

use crate::aiding::gps::{Aiding, VelocityDelta, TRACK_AS_HEADING_SIGMA};
use crate::aiding::heading_sources::HeadingSources;
use crate::filter::lifecycle::Lifecycle;
use crate::flags;
use crate::math::fmath::fabs;
use crate::math::rotation::wrap_pi;

/// The body x axis has a heading only when it is not (nearly) vertical: `|C_b^n[2, 0]|`, the sine
/// of the pitch, below this.
pub const MAX_VERTICAL_X: f64 = 0.95;

/// What the shared GPS handling needs of a filter.
pub trait GpsAided {
    fn aiding(&mut self) -> &mut Aiding;
    fn lifecycle(&self) -> &Lifecycle;
    fn heading_sources(&mut self) -> &mut HeadingSources;
    fn add_flags(&mut self, f: u32);
    /// The current attitude `C_b^n`.
    fn attitude(&mut self) -> Matrix3<f64>;
    /// The heading of the body x axis that the course is compared with, rad.
    fn heading(&mut self) -> f64;
    /// The interval between course fixes to weigh a fix with, s (called once per fix used).
    fn gps_interval(&mut self, t: f64) -> f64;
    /// Sets the heading outright to `yaw` (rad), with the initial heading uncertainty.
    fn set_heading_to(&mut self, yaw: f64);
    /// Replaces the heading's variance (rad²), dropping its correlations.
    fn reset_heading_variance(&mut self, var: f64);
    /// The gated GPS acceleration update; whether it was used.
    fn measure_velocity_delta(&mut self, t: f64, d: &VelocityDelta) -> bool;
    /// The gated heading update by the course innovation `nu` (rad) of variance `r` (rad²).
    fn measure_course(&mut self, t: f64, nu: f64, r: f64, dt: f64) -> bool;
    /// The receiver's GPS velocity noise, m/s.
    fn course_noise(&self) -> f64;
}

/// Whether the body x axis of `c_bn` has a heading.
fn has_heading_axis(c_bn: &Matrix3<f64>) -> bool {
    fabs(c_bn[(2, 0)]) < MAX_VERTICAL_X
}

/// One GPS fix stamped `t` (s) with position `lla` (deg, deg, m) and NED velocity `vel_ned` (m/s).
pub fn update_gps<F: GpsAided>(f: &mut F, t: f64, lla: &Vector3<f64>, vel_ned: &Vector3<f64>) {
    let c_nb = f.attitude().transpose();
    let gm = f.aiding().on_gps(t, lla, vel_ned, &c_nb);
    if gm.rejected {
        f.add_flags(flags::GPS_REJECTED);
        return;
    }
    if !f.lifecycle().initialised {
        return;
    }
    let dt = f.gps_interval(t);
    let settings = f.aiding().settings;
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
