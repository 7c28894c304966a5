//! Turning raw accelerometer, magnetometer and GPS samples into the attitude measurements every
//! estimator uses: levelled roll/pitch with kinematic-acceleration compensation and a weight,
//! calibrated true heading, and GPS course. Shared by the EKF and the MPO so that they see the
//! same measurements and differ only in how they weigh them.

use nalgebra::{Matrix3, Vector3};

use crate::fmath::sqrt;
use crate::fmath::{cos, sin};
use crate::measurement::{gps_course, kinematic_accel, magnetic_heading, tilt_from_accel};
use crate::rotation::wrap_2pi;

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
    pub body_velocity: BodyVelocity,
    /// GPS data older than this no longer aids (compensation and course), s.
    pub gps_timeout: f64,
    /// GPS course is used only above this ground speed, m/s.
    pub gps_min_speed: f64,
    /// The course over ground is the heading (a car); false for an aircraft in wind.
    pub gps_course_is_heading: bool,
    /// Magnetic declination added to the magnetic heading, rad (east positive).
    pub declination: f64,
    /// Harmonic (swinging) calibration `[A, B, C, D, E]`, rad, applied to the magnetic heading
    /// by SYSTEM.md (15); zeros for none.
    pub heading_correction: [f64; 5],
    /// Use the magnetometer at all.
    pub use_mag: bool,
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
            heading_correction: [0.0; 5],
            use_mag: true,
        }
    }
}

impl AidingSettings {
    /// Checks every value, naming the first invalid one.
    pub fn validate(&self) -> Result<(), &'static str> {
        let finite = [
            self.gravity,
            self.accel_reject,
            self.accel_soft,
            self.gps_timeout,
            self.gps_min_speed,
            self.declination,
        ];
        if finite.iter().chain(self.heading_correction.iter()).any(|v| !v.is_finite()) {
            return Err("aiding settings must be finite");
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
    along_track: f64,
}

#[derive(Clone, Debug)]
pub struct Aiding {
    pub settings: AidingSettings,
    fix: Option<Fix>,
}

impl Aiding {
    pub fn new(settings: AidingSettings) -> Self {
        Self { settings, fix: None }
    }

    /// Records a GPS fix at time `t` (s) with NED velocity (m/s); `c_nb` is the current estimate
    /// of `C_n^b`. Returns the course measurement when the course is a heading and valid.
    pub fn on_gps(&mut self, t: f64, v_ned: &Vector3<f64>, c_nb: &Matrix3<f64>) -> Option<Course> {
        let speed = sqrt(v_ned[0] * v_ned[0] + v_ned[1] * v_ned[1] + v_ned[2] * v_ned[2]);
        let along_track = match self.fix {
            // Fixes further apart than the timeout say nothing about the present acceleration.
            Some(prev) if t - prev.t > 0.0 && t - prev.t <= self.settings.gps_timeout => {
                (speed - prev.speed) / (t - prev.t)
            }
            _ => 0.0,
        };
        let v_b = match self.settings.body_velocity {
            BodyVelocity::Forward => Vector3::new(speed, 0.0, 0.0),
            BodyVelocity::FromGps => c_nb * v_ned,
        };
        let course = gps_course(v_ned, self.settings.gps_min_speed);
        self.fix = Some(Fix { t, speed, course, v_b, along_track });
        if self.settings.gps_course_is_heading {
            course.map(|yaw| Course { yaw, speed })
        } else {
            None
        }
    }

    /// The latest valid GPS course (rad), whether or not it is a heading; for initialisation.
    pub fn latest_course(&self, t: f64) -> Option<f64> {
        self.fix.filter(|f| t - f.t <= self.settings.gps_timeout).and_then(|f| f.course)
    }

    /// Roll/pitch from the accelerometer `f` (m/s^2) at time `t` with body rate `omega` (rad/s),
    /// or `None` when `|f_c|` is too far from gravity to be levelled on.
    pub fn tilt(&self, t: f64, omega: &Vector3<f64>, f: &Vector3<f64>) -> Option<Tilt> {
        let mut fc = *f;
        let mut compensated = false;
        if self.settings.accel_compensation {
            if let Some(fix) = self.fix.filter(|x| t - x.t <= self.settings.gps_timeout && t >= x.t) {
                // Speed extrapolated from the fix with the along-track acceleration.
                let scale = if fix.speed > 0.5 {
                    (fix.speed + fix.along_track * (t - fix.t)).max(0.0) / fix.speed
                } else {
                    1.0
                };
                fc -= kinematic_accel(omega, &(fix.v_b * scale), fix.along_track);
                compensated = true;
            }
        }
        let dev = (fc.norm() - self.settings.gravity).abs();
        if dev > self.settings.accel_reject {
            return None;
        }
        let (roll, pitch) = tilt_from_accel(&fc);
        let r = dev / self.settings.accel_soft;
        Some(Tilt { roll, pitch, variance_scale: 1.0 + r * r, compensated })
    }

    /// Calibrated true heading (rad, [0, 2π)) of the field `m` at the given roll and pitch.
    pub fn heading(&self, m: &Vector3<f64>, roll: f64, pitch: f64) -> f64 {
        let psi = magnetic_heading(m, roll, pitch);
        let [a, b, c, d, e] = self.settings.heading_correction;
        let (s1, c1) = (sin(psi), cos(psi));
        let (s2, c2) = (2.0 * s1 * c1, c1 * c1 - s1 * s1);
        wrap_2pi(psi + a + b * s1 + c * c1 + d * s2 + e * c2 + self.settings.declination)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rotation::{dcm_from_euler, Euler};

    #[test]
    fn compensation_levels_a_turning_car() {
        // A level car at 20 m/s turning at 0.3 rad/s: the accelerometer sees 6 m/s^2 sideways.
        let mut a = Aiding::new(AidingSettings { body_velocity: BodyVelocity::Forward, ..Default::default() });
        let g = 9.80665;
        let f = Vector3::new(0.0, 6.0, -g);
        let omega = Vector3::new(0.0, 0.0, 0.3);
        let raw = a.tilt(0.0, &omega, &f);
        assert!(raw.is_none() || raw.unwrap().roll.abs() > 0.3);
        a.on_gps(0.0, &Vector3::new(0.0, 20.0, 0.0), &Matrix3::identity());
        let t = a.tilt(0.5, &omega, &f).unwrap();
        assert!(t.compensated && t.roll.abs() < 1e-12 && t.pitch.abs() < 1e-12);
        assert!((t.variance_scale - 1.0).abs() < 1e-12);
        // Stale GPS stops aiding.
        let stale = a.tilt(10.0, &omega, &f);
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
    fn course_only_when_it_is_a_heading() {
        let v = Vector3::new(10.0, 10.0, 0.0);
        let mut car = Aiding::new(AidingSettings { gps_course_is_heading: true, ..Default::default() });
        let c = car.on_gps(0.0, &v, &Matrix3::identity()).unwrap();
        assert!((c.yaw - core::f64::consts::FRAC_PI_4).abs() < 1e-12);
        let mut plane = Aiding::new(AidingSettings::default());
        assert!(plane.on_gps(0.0, &v, &Matrix3::identity()).is_none());
        assert!(plane.latest_course(0.5).is_some());
    }
}
