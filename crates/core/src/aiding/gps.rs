//! Turning raw accelerometer, magnetometer and GPS samples into the attitude measurements every
//! estimator uses: levelled roll/pitch with kinematic-acceleration compensation and a weight,
//! calibrated true heading, and GPS course. Shared by the EKF and the MPO so that they see the
//! same measurements and differ only in how they weigh them.

use super::heading_sources::HeadingSourceSettings;
use nalgebra::{Matrix3, Vector3};

use crate::math::fmath::{cos, fabs, sin, sqrt};
use crate::model::measurement::{gps_course, kinematic_accel, magnetic_heading_sin_cos, tilt_from_accel, tilt_from_accel_near};
use crate::math::rotation::{wrap_2pi, EulerTrig, SinCos};

/// How the body-frame velocity used for acceleration compensation is formed from GPS.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum BodyVelocity {
    /// `v_b = (V, 0, 0)` with `V` the GPS ground speed: a car without side slip. Insensitive to
    /// heading errors.
    Forward,
    /// `v_b = C_n^b v_n` at the GPS fix, held in body axes until the next fix: keeps the crab
    /// and climb components of an aircraft's ground velocity.
    FromGps,
}

/// Heading uncertainty (rad) when an aircraft's track starts the heading of a filter without a
/// magnetometer (crab up to ~15°, and more while taxiing); its GPS acceleration updates then
/// refine it.
pub const TRACK_AS_HEADING_SIGMA: f64 = 0.5;

/// Settings shared by all estimators for forming measurements. Units in the field names' docs.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct AidingSettings {
    /// Local gravity magnitude, m/s^2.
    pub gravity: f64,
    /// Skip the accelerometer update when `| |f_c| − g |` exceeds this, m/s^2.
    pub accel_reject: f64,
    /// Below the rejection bound the tilt noise is inflated by `1 + (dev / accel_soft)^2`, m/s^2.
    pub accel_soft: f64,
    /// Remove the kinematic acceleration estimated from GPS before levelling.
    pub accel_compensation: bool,
    /// The body velocity for the kinematic acceleration: "forward", `(V, 0, 0)` with `V` the GPS
    /// ground speed (a car without side slip), or "gps", the GPS velocity rotated into the body at
    /// each fix and held until the next (keeps an aircraft's crab and climb).
    pub body_velocity: BodyVelocity,
    /// GPS data older than this no longer aids (compensation and course), s.
    pub gps_timeout: f64,
    /// GPS course is used only above this ground speed, m/s.
    pub gps_min_speed: f64,
    /// The course over ground is the heading (a car); false for an aircraft in wind.
    pub gps_course_is_heading: bool,
    /// Magnetic declination added to the magnetic heading, rad (east positive).
    pub declination: f64,
    /// Without a magnetometer heading, the GPS track (the course over ground, above
    /// `gps_min_speed`) starts the heading within [`TRACK_AS_HEADING_SIGMA`], where the course is
    /// not a heading: an aircraft's track is its heading up to the crab angle, and its GPS
    /// acceleration in turns then refines it. Off where the track says nothing of the heading (a
    /// multicopter flies in any direction): the yaw then stays relative (`HEADING_UNINITIALISED`).
    pub track_starts_heading: bool,
    /// Harmonic (swinging) calibration `[A, B, C, D, E]`, rad, added to the magnetic heading ψ as
    /// `A + B sin ψ + C cos ψ + D sin 2ψ + E cos 2ψ`; zeros for none.
    pub heading_correction: [f64; 5],
    /// Use the magnetometer at all.
    pub use_mag: bool,
    /// Form the GPS acceleration measurement ([`VelocityDelta`]) at each fix.
    pub gps_accel_update: bool,
    /// Keep levelling on every accelerometer sample while GPS is fresh. Off for aircraft,
    /// whose turns and turbulence the per-sample compensation cannot follow: the GPS
    /// acceleration measurement then carries the tilt.
    pub accel_when_gps: bool,
    /// A GPS fix whose velocity change since the last accepted fix, as an acceleration, differs in
    /// norm from the accelerometer's over the same interval by more than this is a glitch and is
    /// not used (levelling, compensation, course, GPS acceleration), m/s^2; 0 disables the check.
    /// Norms, so that the test does not depend on the attitude estimate it protects.
    pub gps_max_accel_mismatch: f64,
    /// After fixes have been rejected for this long, s, the next one starts afresh: the rejected
    /// run may have been the truth and the accepted fix before it the glitch.
    pub gps_glitch_recover: f64,
    /// Whether to believe the magnetometer against the GPS course, and its online calibration.
    pub heading_sources: HeadingSourceSettings,
}

impl Default for AidingSettings {
    fn default() -> Self {
        Self {
            gravity: 9.80665,
            accel_reject: 2.0,
            accel_soft: 0.5,
            accel_compensation: true,
            body_velocity: BodyVelocity::FromGps,
            gps_timeout: 2.5,
            gps_min_speed: 3.0,
            gps_course_is_heading: false,
            declination: 0.0,
            track_starts_heading: false,
            heading_correction: [0.0; 5],
            use_mag: true,
            gps_accel_update: true,
            accel_when_gps: true,
            gps_max_accel_mismatch: 5.0,
            gps_glitch_recover: 3.0,
            heading_sources: HeadingSourceSettings::default(),
        }
    }
}

impl AidingSettings {
    /// Whether the specific force `f` (m/s^2) can be levelled on: its norm within
    /// `accel_reject` of gravity. Roll and pitch from a sample in free fall or a shock are
    /// arbitrary (a zero reading gives roll 180°), so the estimators do not start from one.
    pub fn can_level(&self, f: &Vector3<f64>) -> bool {
        fabs(f.norm() - self.gravity) <= self.accel_reject
    }

    /// Whether a GPS fix starts the heading of a filter that has none: the course where it is the
    /// heading and the magnetometer is off, the track where `track_starts_heading`. (Where the
    /// course is the heading and the magnetometer on but silent, the course update starts it.)
    pub fn gps_starts_heading(&self) -> bool {
        if self.gps_course_is_heading { !self.use_mag } else { self.track_starts_heading }
    }

    /// Checks every value, naming the first invalid one.
    pub fn validate(&self) -> Result<(), &'static str> {
        self.heading_sources.validate()?;
        let finite = [
            (self.gravity, "gravity must be finite (m/s^2)"),
            (self.accel_reject, "accel_reject must be finite (m/s^2)"),
            (self.accel_soft, "accel_soft must be finite (m/s^2)"),
            (self.gps_timeout, "gps_timeout must be finite (s)"),
            (self.gps_min_speed, "gps_min_speed must be finite (m/s)"),
            (self.gps_max_accel_mismatch, "gps_max_accel_mismatch must be finite (m/s^2)"),
            (self.gps_glitch_recover, "gps_glitch_recover must be finite (s)"),
        ];
        if let Some(&(_, msg)) = finite.iter().find(|(v, _)| !v.is_finite()) {
            return Err(msg);
        }
        if self.heading_correction.iter().any(|v| !v.is_finite()) {
            return Err("heading_correction must be 5 finite numbers (rad)");
        }
        // A declination beyond ±π rad is not an angle east of north but one given in degrees.
        if !(fabs(self.declination) <= core::f64::consts::PI) {
            return Err("declination must be within ±π rad (east positive; was it given in degrees?)");
        }
        if self.gravity <= 0.0 {
            return Err("gravity must be positive (m/s^2)");
        }
        if self.accel_reject <= 0.0 || self.accel_soft <= 0.0 {
            return Err("accel_reject and accel_soft must be positive (m/s^2)");
        }
        if self.gps_timeout <= 0.0 || self.gps_min_speed < 0.0 {
            return Err("gps_timeout must be positive (s) and gps_min_speed non-negative (m/s)");
        }
        if self.gps_max_accel_mismatch < 0.0 || self.gps_glitch_recover < 0.0 {
            return Err("gps_max_accel_mismatch (m/s^2) and gps_glitch_recover (s) must be non-negative");
        }
        Ok(())
    }
}

/// A roll/pitch measurement from the accelerometer.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Tilt {
    pub roll: f64,
    pub pitch: f64,
    /// Multiplier of the nominal tilt noise variance (≥ 1).
    pub variance_scale: f64,
    /// Whether GPS compensation was applied.
    pub compensated: bool,
}

/// A heading measurement from the GPS course, with its standard deviation scale `1/speed`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Course {
    pub yaw: f64,
    pub speed: f64,
}

/// The GPS-derived state needed between fixes.
#[derive(Clone, Copy, Debug, Default)]
struct Fix {
    t: f64,
    speed: f64,
    course: Option<f64>,
    v_b: Vector3<f64>,
    /// Along-track acceleration averaged over the interval that ended at this fix, m/s^2.
    along_track: f64,
    /// Means over that interval of the along-track specific force and of the along-track
    /// component of the estimated gravity, m/s^2 (see [`Aiding::tilt`]).
    mean_f: f64,
    mean_g: f64,
    /// Whether the interval means exist (false at the first fix and after a GPS gap).
    has_window: bool,
}

/// Sums over the current GPS interval, for the interval means of [`Fix`].
#[derive(Clone, Copy, Debug, Default)]
struct Window {
    sum_f: f64,
    sum_g: f64,
    n: u32,
    /// Sum of the specific force rotated into NED with the running estimate, m/s^2.
    sum_f_n: Vector3<f64>,
    n_f_n: u32,
}

/// The GPS acceleration measurement of one fix interval: over `(t_prev, t]` the mean NED
/// acceleration is exactly `(v_k − v_{k−1}) / Δt`, and the mean specific force is that minus
/// gravity, so with the specific force rotated by the estimate, `f̄_n`, the residual
/// `nu = (v_k − v_{k−1}) / Δt − g_n − f̄_n` equals `φ × f̄_n` for a small attitude error `φ`
/// (NED, the rotation that corrects the estimate). It observes tilt without any lag or
/// dependence on how the vehicle turned within the interval, and heading whenever the
/// vehicle accelerates horizontally.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct VelocityDelta {
    /// Residual, m/s^2 (NED).
    pub nu: Vector3<f64>,
    /// Mean specific force in NED over the interval, m/s^2.
    pub f_mean_n: Vector3<f64>,
    /// Interval length, s.
    pub dt: f64,
}

/// What a GPS fix yields for the estimators.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct GpsMeasurements {
    pub course: Option<Course>,
    pub velocity_delta: Option<VelocityDelta>,
    /// The fix was a glitch (`gps_max_accel_mismatch`) and was not used.
    pub rejected: bool,
}

#[derive(Clone, Debug)]
pub struct Aiding {
    pub settings: AidingSettings,
    fix: Option<Fix>,
    window: Window,
    last_vel: Option<(f64, Vector3<f64>)>,
    /// Time of the first fix of the current run of rejected ones.
    rejected_since: Option<f64>,
}

impl Aiding {
    pub fn new(settings: AidingSettings) -> Self {
        Self { settings, fix: None, window: Window::default(), last_vel: None, rejected_since: None }
    }

    pub fn has_gps(&self) -> bool {
        self.last_vel.is_some()
    }

    /// Whether a GPS fix recent enough to aid at time `t` exists.
    pub fn gps_fresh(&self, t: f64) -> bool {
        self.fix.is_some_and(|f| t >= f.t && t - f.t <= self.settings.gps_timeout)
    }

    /// Adds one accelerometer sample, rotated into NED by the current estimate `c_bn`, to the
    /// interval mean of the GPS acceleration measurement.
    #[inline]
    pub fn accumulate(&mut self, f: &Vector3<f64>, c_bn: &Matrix3<f64>) {
        if self.settings.gps_accel_update {
            self.window.sum_f_n += c_bn * f;
            self.window.n_f_n += 1;
        }
    }

    /// Records a GPS fix at time `t` (s) with NED velocity (m/s); `c_nb` is the current estimate
    /// of `C_n^b`. Returns the course (when the course is a heading and valid) and the GPS
    /// acceleration measurement (when the previous fix is recent and the interval has samples).
    pub fn on_gps(&mut self, t: f64, v_ned: &Vector3<f64>, c_nb: &Matrix3<f64>) -> GpsMeasurements {
        let speed = sqrt(v_ned[0] * v_ned[0] + v_ned[1] * v_ned[1] + v_ned[2] * v_ned[2]);
        let g_n = Vector3::new(0.0, 0.0, self.settings.gravity);
        let mut w = core::mem::take(&mut self.window);
        let max = self.settings.gps_max_accel_mismatch;
        if let Some((tp, vp)) = self.last_vel.filter(|&(tp, _)| max > 0.0 && t > tp && t - tp <= self.settings.gps_timeout && w.n_f_n > 0) {
            let a_gps = (v_ned - vp) / (t - tp) - g_n;
            let f_mean_n = w.sum_f_n / f64::from(w.n_f_n);
            if fabs(a_gps.norm() - f_mean_n.norm()) > max {
                let since = *self.rejected_since.get_or_insert(t);
                if t - since < self.settings.gps_glitch_recover {
                    // The interval goes on to the next fix: keep what the accelerometer saw.
                    self.window = w;
                    return GpsMeasurements { rejected: true, ..Default::default() };
                }
                // Rejected for long enough: this fix starts afresh, measuring nothing yet.
                self.fix = None;
                self.last_vel = None;
                w = Window::default();
            }
        }
        self.rejected_since = None;
        let velocity_delta = match self.last_vel {
            Some((tp, vp)) if self.settings.gps_accel_update && t > tp && t - tp <= self.settings.gps_timeout && w.n_f_n > 0 => {
                let dt = t - tp;
                let f_mean_n = w.sum_f_n / f64::from(w.n_f_n);
                Some(VelocityDelta { nu: (v_ned - vp) / dt - g_n - f_mean_n, f_mean_n, dt })
            }
            _ => None,
        };
        self.last_vel = Some((t, *v_ned));
        let (along_track, mean_f, mean_g, has_window) = match self.fix {
            // Fixes further apart than the timeout say nothing about the present acceleration.
            Some(prev) if t - prev.t > 0.0 && t - prev.t <= self.settings.gps_timeout && w.n > 0 => {
                let n = f64::from(w.n);
                ((speed - prev.speed) / (t - prev.t), w.sum_f / n, w.sum_g / n, true)
            }
            _ => (0.0, 0.0, 0.0, false),
        };
        let v_b = match self.settings.body_velocity {
            BodyVelocity::Forward => Vector3::new(speed, 0.0, 0.0),
            BodyVelocity::FromGps => c_nb * v_ned,
        };
        let course = gps_course(v_ned, self.settings.gps_min_speed);
        self.fix = Some(Fix { t, speed, course, v_b, along_track, mean_f, mean_g, has_window });
        let course = if self.settings.gps_course_is_heading { course.map(|yaw| Course { yaw, speed }) } else { None };
        GpsMeasurements { course, velocity_delta, rejected: false }
    }

    /// The latest valid GPS course (rad), whether or not it is a heading; for initialisation.
    pub fn latest_course(&self, t: f64) -> Option<f64> {
        self.fix.filter(|f| t - f.t <= self.settings.gps_timeout).and_then(|f| f.course)
    }

    /// Roll/pitch from the accelerometer `f` (m/s^2) at time `t` with body rate `omega` (rad/s)
    /// and the current roll/pitch estimate (rad), or `None` when `|f_c|` is too far from
    /// gravity to be levelled on.
    ///
    /// The lateral and vertical kinematic acceleration is `ω × v_b`, known at once from the
    /// gyro. The along-track part is known from GPS only as an average over the last fix
    /// interval, up to 1.5 s old: used as it is, it lags and tilts pitch whenever the vehicle
    /// speeds up or brakes. So it is brought up to date with the accelerometer itself: along
    /// the track `a_u = f_u + g_u` (`g_u` the estimated gravity component), hence
    /// `a_u(t) = ā_u(GPS) + (f_u(t) − f̄_u) + (g_u(t) − ḡ_u)` over the same interval. The
    /// resulting measurement carries the interval-averaged pitch error, free of lag.
    pub fn tilt(&mut self, t: f64, omega: &Vector3<f64>, f: &Vector3<f64>, roll: f64, pitch: f64) -> Option<Tilt> {
        self.tilt_with(t, omega, f, roll, pitch, None)
    }

    /// [`tilt`](Self::tilt) with the levelled angles computed relative to `reference`, an
    /// attitude close to them (the estimate before the step): the same result to rounding,
    /// cheaper ([`tilt_from_accel_near`]).
    pub fn tilt_near(&mut self, t: f64, omega: &Vector3<f64>, f: &Vector3<f64>, roll: f64, pitch: f64, reference: &EulerTrig) -> Option<Tilt> {
        self.tilt_with(t, omega, f, roll, pitch, Some(reference))
    }

    /// Whether the accelerometer's tilt is set aside at `t` by design (`accel_when_gps` off while
    /// GPS is fresh), rather than rejected for a disturbance.
    pub fn accel_set_aside(&self, t: f64) -> bool {
        !self.settings.accel_when_gps && self.gps_fresh(t)
    }

    fn tilt_with(&mut self, t: f64, omega: &Vector3<f64>, f: &Vector3<f64>, roll: f64, pitch: f64, reference: Option<&EulerTrig>) -> Option<Tilt> {
        if self.accel_set_aside(t) {
            return None;
        }
        let mut fc = *f;
        let mut compensated = false;
        if self.settings.accel_compensation {
            if let Some(fix) = self.fix.filter(|x| t - x.t <= self.settings.gps_timeout && t >= x.t) {
                let speed = fix.v_b.norm();
                let mut along = fix.along_track;
                if speed > 0.5 {
                    let u = fix.v_b / speed;
                    let g = self.settings.gravity;
                    let g_b = Vector3::new(-sin(pitch), sin(roll) * cos(pitch), cos(roll) * cos(pitch)) * g;
                    let (f_u, g_u) = (f.dot(&u), g_b.dot(&u));
                    self.window.sum_f += f_u;
                    self.window.sum_g += g_u;
                    self.window.n += 1;
                    if fix.has_window {
                        along += (f_u - fix.mean_f) + (g_u - fix.mean_g);
                    }
                }
                let v_now = if fix.speed > 0.5 {
                    fix.v_b * ((fix.speed + along * (t - fix.t)).max(0.0) / fix.speed)
                } else {
                    fix.v_b
                };
                fc -= kinematic_accel(omega, &v_now, along);
                compensated = true;
            }
        }
        let dev = fabs(fc.norm() - self.settings.gravity);
        if dev > self.settings.accel_reject {
            return None;
        }
        let (roll, pitch) = match reference {
            Some(r) => tilt_from_accel_near(&fc, r),
            None => tilt_from_accel(&fc),
        };
        let r = dev / self.settings.accel_soft;
        Some(Tilt { roll, pitch, variance_scale: 1.0 + r * r, compensated })
    }

    /// Calibrated true heading (rad, [0, 2π)) of the field `m` at the given roll and pitch.
    pub fn heading(&self, m: &Vector3<f64>, roll: f64, pitch: f64) -> f64 {
        self.heading_sin_cos(m, SinCos::of(roll), SinCos::of(pitch))
    }

    /// [`heading`](Self::heading) from the sines and cosines of roll and pitch.
    #[inline]
    pub fn heading_sin_cos(&self, m: &Vector3<f64>, roll: SinCos, pitch: SinCos) -> f64 {
        let psi = magnetic_heading_sin_cos(m, roll, pitch);
        if self.settings.heading_correction == [0.0; 5] {
            return wrap_2pi(psi + self.settings.declination);
        }
        let [a, b, c, d, e] = self.settings.heading_correction;
        let (s1, c1) = (sin(psi), cos(psi));
        let (s2, c2) = (2.0 * s1 * c1, c1 * c1 - s1 * s1);
        wrap_2pi(psi + a + b * s1 + c * c1 + d * s2 + e * c2 + self.settings.declination)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::math::rotation::{dcm_from_euler, Euler};

    #[test]
    fn compensation_levels_a_turning_car() {
        // A level car at 20 m/s turning at 0.3 rad/s: the accelerometer sees 6 m/s^2 sideways.
        let mut a = Aiding::new(AidingSettings { body_velocity: BodyVelocity::Forward, ..Default::default() });
        let g = 9.80665;
        let f = Vector3::new(0.0, 6.0, -g);
        let omega = Vector3::new(0.0, 0.0, 0.3);
        let raw = a.tilt(0.0, &omega, &f, 0.0, 0.0);
        assert!(raw.is_none() || raw.unwrap().roll.abs() > 0.3);
        a.on_gps(0.0, &Vector3::new(0.0, 20.0, 0.0), &Matrix3::identity());
        let t = a.tilt(0.5, &omega, &f, 0.0, 0.0).unwrap();
        assert!(t.compensated && t.roll.abs() < 1e-12 && t.pitch.abs() < 1e-12);
        assert!((t.variance_scale - 1.0).abs() < 1e-12);
        // Stale GPS stops aiding.
        let stale = a.tilt(10.0, &omega, &f, 0.0, 0.0);
        assert!(stale.map_or(true, |s| !s.compensated));
    }

    #[test]
    fn harmonic_correction_and_declination_are_added() {
        let s = AidingSettings {
            declination: 0.1,
            heading_correction: [0.01, 0.02, 0.03, 0.04, 0.05],
            ..Default::default()
        };
        let a = Aiding::new(s);
        let e = Euler::new(0.0, 0.0, 1.0);
        let m = dcm_from_euler(&e).transpose() * Vector3::new(20.0, 0.0, 40.0);
        let psi: f64 = 1.0;
        let expected = psi + 0.01 + 0.02 * psi.sin() + 0.03 * psi.cos() + 0.04 * (2.0 * psi).sin()
            + 0.05 * (2.0 * psi).cos() + 0.1;
        assert!((a.heading(&m, 0.0, 0.0) - expected).abs() < 1e-12);
    }

    #[test]
    fn velocity_delta_observes_attitude_error() {
        // Constant NED acceleration; the estimate is off by a small rotation φ: the residual
        // must be φ × f̄_n.
        let a_n = Vector3::new(1.5, -2.0, 0.3);
        let g = 9.80665;
        let truth = dcm_from_euler(&Euler::new(0.2, -0.1, 0.7));
        let phi = Vector3::new(0.004, -0.003, 0.01);
        let est = (Matrix3::identity() - crate::math::rotation::skew(&phi)) * truth;
        let f_b = truth.transpose() * (a_n - Vector3::new(0.0, 0.0, g));
        let mut a = Aiding::new(AidingSettings { gravity: g, ..Default::default() });
        let v0 = Vector3::new(10.0, 0.0, 0.0);
        assert!(a.on_gps(0.0, &v0, &truth.transpose()).velocity_delta.is_none());
        for _ in 0..100 {
            a.accumulate(&f_b, &est);
        }
        let d = a.on_gps(1.0, &(v0 + a_n), &truth.transpose()).velocity_delta.unwrap();
        let expected = phi.cross(&d.f_mean_n);
        // Equal to first order in φ: the remainder is about |φ|²|f|/2.
        assert!((d.nu - expected).norm() < 0.02 * expected.norm(), "{} vs {}", d.nu, expected);
    }

    #[test]
    fn course_only_when_it_is_a_heading() {
        let v = Vector3::new(10.0, 10.0, 0.0);
        let mut car = Aiding::new(AidingSettings { gps_course_is_heading: true, ..Default::default() });
        let c = car.on_gps(0.0, &v, &Matrix3::identity()).course.unwrap();
        assert!((c.yaw - core::f64::consts::FRAC_PI_4).abs() < 1e-12);
        let mut plane = Aiding::new(AidingSettings::default());
        assert!(plane.on_gps(0.0, &v, &Matrix3::identity()).course.is_none());
        assert!(plane.latest_course(0.5).is_some());
    }

    #[test]
    fn a_gps_glitch_is_rejected_and_the_run_recovers() {
        // Level and at rest: the accelerometer says no acceleration; a fix 72 m/s off is a glitch.
        let g = 9.80665;
        // A long timeout, so that the run of rejected fixes below is compared with the last good one.
        let mut a = Aiding::new(AidingSettings { gravity: g, gps_timeout: 10.0, ..Default::default() });
        let f_b = Vector3::new(0.0, 0.0, -g);
        let still = Vector3::new(10.0, 0.0, 0.0);
        let fix = |a: &mut Aiding, t: f64, v: Vector3<f64>| {
            for _ in 0..100 {
                a.accumulate(&f_b, &Matrix3::identity());
            }
            a.on_gps(t, &v, &Matrix3::identity())
        };
        assert!(!fix(&mut a, 0.0, still).rejected);
        assert!(fix(&mut a, 1.0, still).velocity_delta.is_some());
        let glitch = still + Vector3::new(72.0, 0.0, 0.0);
        let r = fix(&mut a, 2.0, glitch);
        assert!(r.rejected && r.course.is_none() && r.velocity_delta.is_none());
        // The next good fix is measured against the last accepted one, over both intervals.
        let d = fix(&mut a, 3.0, still).velocity_delta.unwrap();
        assert!((d.dt - 2.0).abs() < 1e-12 && d.nu.norm() < 1e-9, "{d:?}");
        // A lasting change (the glitch was the old fixes) is accepted after gps_glitch_recover.
        let moved = still + Vector3::new(60.0, 0.0, 0.0);
        assert!(fix(&mut a, 4.0, moved).rejected);
        assert!(fix(&mut a, 6.0, moved).rejected);
        let restart = fix(&mut a, 7.0, moved);
        assert!(!restart.rejected && restart.velocity_delta.is_none(), "{restart:?}");
        assert!(!fix(&mut a, 8.5, moved).rejected);
        // Off: nothing is rejected.
        let mut off = Aiding::new(AidingSettings { gravity: g, gps_max_accel_mismatch: 0.0, ..Default::default() });
        fix(&mut off, 0.0, still);
        assert!(!fix(&mut off, 1.0, glitch).rejected);
    }

}
