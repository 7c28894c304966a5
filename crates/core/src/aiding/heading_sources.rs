//! Which heading source to believe. Where the GPS course is the vehicle's heading (a car), the
//! magnetometer has to earn its weight: its heading is compared with the course while moving, and
//! a magnetometer that disagrees (a car's hard iron, a field bent by the body or the road) is
//! distrusted, so that the heading comes from the course and the gyro alone instead of being
//! pulled away by the field and then gating the course out. Beside the judgement, the paper's
//! harmonic (swinging) deviation `δψ(ψ̂) = A + B sin ψ̂ + C cos ψ̂ + D sin 2ψ̂ + E cos 2ψ̂` is learned
//! online against the course, so that after the vehicle has turned through enough headings the
//! corrected magnetometer holds the heading when the GPS is lost.
//!
//! Everything here is per sample, without allocation; the time constants are in seconds, so the
//! judgement does not depend on the sensors' rates.

use crate::calib::harmonic::{harmonic_apply, RlsStatus};
use crate::calib::online::{LevelField, OnlineCalibration, OnlineState};
use crate::math::fmath::{atan2, cos, exp, sin, sqrt};
use crate::math::rotation::wrap_pi;

/// Settings of the magnetometer-against-course judgement and of the online harmonic calibration.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct HeadingSourceSettings {
    /// Judge the magnetometer against the GPS course where the course is a heading.
    pub mag_course_check: bool,
    /// Time constant of the running mean square of the magnetic-minus-course heading, s.
    pub mag_course_tau: f64,
    /// The magnetometer is distrusted when the RMS magnetic-minus-course heading exceeds this, rad.
    pub mag_course_max_rms: f64,
    /// A distrusted magnetometer is trusted again when the RMS falls below this, rad (below
    /// `mag_course_max_rms`: the gap keeps a borderline magnetometer from switching on every fix).
    pub mag_course_trust_rms: f64,
    /// Course fixes compared before a first verdict (and again after the correction changes).
    pub mag_course_min_fixes: u32,
    /// Learn the magnetometer's calibration online against the GPS course: the level field model
    /// (horizontal hard iron and the field's direction), then the harmonic deviation of its heading.
    pub online_harmonic: bool,
}

impl Default for HeadingSourceSettings {
    fn default() -> Self {
        let deg = core::f64::consts::PI / 180.0;
        Self {
            mag_course_check: true,
            mag_course_tau: 30.0,
            mag_course_max_rms: 15.0 * deg,
            mag_course_trust_rms: 8.0 * deg,
            mag_course_min_fixes: 10,
            online_harmonic: true,
        }
    }
}

impl HeadingSourceSettings {
    /// Checks every value, naming the first invalid one.
    pub fn validate(&self) -> Result<(), &'static str> {
        crate::ranges::check_ranges(
            &[
                (self.mag_course_tau, "mag_course_tau must be positive (s)"),
                (self.mag_course_max_rms, "mag_course_max_rms must be positive (rad)"),
                (self.mag_course_trust_rms, "mag_course_trust_rms must be positive (rad)"),
            ],
            &[],
        )?;
        if self.mag_course_trust_rms > self.mag_course_max_rms {
            return Err("mag_course_trust_rms must not exceed mag_course_max_rms (rad)");
        }
        Ok(())
    }
}

/// What the comparison with the course says of the magnetometer.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum MagTrust {
    /// Not (yet) compared with enough course fixes: used as configured.
    Unproven,
    /// Agrees with the course.
    Trusted,
    /// Disagrees with the course: not used.
    Distrusted,
}

/// The latest magnetometer sample, kept until the next course fix.
#[derive(Clone, Copy, Debug)]
struct MagSample {
    t: f64,
    field: MagField,
}

/// A magnetometer sample's field as a filter has it.
#[derive(Clone, Copy, Debug)]
enum MagField {
    /// Levelled (tilt-compensated), forward and right, with the filter's yaw when it was
    /// measured (rad), which carries the course back to the sample's time.
    Levelled { hx: f64, hy: f64, yaw: f64 },
    /// North and east in the estimated NED frame, with the north and east components of the body
    /// x axis then: levelled only if a course fix comes to compare it with
    /// ([`level_into_heading`]), which saves a filter without GPS an arctangent, a sine and a
    /// cosine per sample.
    Ned { n: f64, e: f64, x_n: f64, x_e: f64 },
}

impl MagField {
    /// `(hx, hy, yaw)`: the levelled field and the yaw.
    fn levelled(self) -> (f64, f64, f64) {
        match self {
            MagField::Levelled { hx, hy, yaw } => (hx, hy, yaw),
            MagField::Ned { n, e, x_n, x_e } => level_into_heading(n, e, x_n, x_e),
        }
    }
}

/// The horizontal field `(n, e)` (NED) in the heading frame (forward, right) of a body whose x
/// axis has the north and east components `(x_n, x_e)`: `(hx, hy, yaw)`, the yaw that heading (rad).
#[inline]
pub fn level_into_heading(n: f64, e: f64, x_n: f64, x_e: f64) -> (f64, f64, f64) {
    let yaw = atan2(x_e, x_n);
    let (sy, cy) = (sin(yaw), cos(yaw));
    (n * cy + e * sy, -n * sy + e * cy, yaw)
}

/// Verdict on the magnetometer and its online calibration; one per filter.
#[derive(Clone, Copy, Debug)]
pub struct HeadingSources {
    s: HeadingSourceSettings,
    /// The heading correction and declination configured by the user, rad.
    configured: [f64; 5],
    declination: f64,
    online: Option<OnlineCalibration>,
    last_mag: Option<MagSample>,
    last_fix_t: f64,
    mean_sq: f64,
    fixes: u32,
    trust: MagTrust,
    /// Whether the disagreement statistics describe the learned heading (not the configured one).
    judging_learned: bool,
}

/// A magnetometer sample older than this (s) at a course fix is not compared with it: the yaw
/// carried over the interval would add the gyro's drift to the disagreement.
const MAX_MAG_AGE: f64 = 1.0;

impl HeadingSources {
    /// `configured` is the harmonic correction set by the user (zeros for none) and `declination`
    /// (rad, east positive) the one that turns magnetic into true heading; both are used until the
    /// online calibration has learned its own.
    pub fn new(s: HeadingSourceSettings, configured: [f64; 5], declination: f64) -> Self {
        Self {
            s,
            configured,
            declination,
            online: if s.online_harmonic { OnlineCalibration::new() } else { None },
            last_mag: None,
            last_fix_t: f64::NAN,
            mean_sq: 0.0,
            fixes: 0,
            trust: MagTrust::Unproven,
            judging_learned: false,
        }
    }

    pub fn settings(&self) -> &HeadingSourceSettings {
        &self.s
    }

    /// The verdict on the magnetometer.
    pub fn trust(&self) -> MagTrust {
        self.trust
    }

    /// Whether the magnetometer may be used for heading now.
    pub fn mag_usable(&self) -> bool {
        self.trust != MagTrust::Distrusted
    }

    /// The learned level field model, once published.
    pub fn level_field(&self) -> Option<LevelField> {
        self.online.as_ref().and_then(|o| o.level_field())
    }

    /// The learned harmonic coefficients `[A, B, C, D, E]` (rad) of the level model's heading.
    pub fn harmonic(&self) -> Option<[f64; 5]> {
        self.online.as_ref().and_then(|o| o.harmonic().coefficients())
    }

    /// What the online calibration has seen and learned, `None` when it is off.
    pub fn online_state(&self) -> Option<OnlineState> {
        self.online.as_ref().map(|o| o.state())
    }

    /// Whether the online calibration's heading is in use: learned, and no harmonic correction
    /// configured (which is kept).
    pub fn learned_in_use(&self) -> bool {
        self.level_field().is_some() && self.configured == [0.0; 5]
    }

    /// State of the online harmonic stage, `None` when the online calibration is off.
    pub fn harmonic_status(&self) -> Option<RlsStatus> {
        self.online.as_ref().map(|o| o.harmonic().status())
    }

    /// Running RMS of the magnetic heading in use minus the course (rad), once compared.
    pub fn disagreement_rms(&self) -> Option<f64> {
        (self.fixes > 0).then(|| sqrt(self.mean_sq))
    }

    /// True heading (rad) of the levelled field `(hx, hy)`: the online calibration's once it has
    /// one, else the configured correction and declination; `None` when the learned model leaves
    /// no field to point with.
    pub fn heading(&self, hx: f64, hy: f64) -> Option<f64> {
        match self.online.as_ref().filter(|o| o.level_field().is_some() && self.configured == [0.0; 5]) {
            Some(o) => o.heading(hx, hy),
            None => Some(wrap_pi(harmonic_apply(&self.configured, atan2(-hy, hx)) + self.declination)),
        }
    }

    /// The online calibration's heading (rad) of the levelled field, where it replaces the
    /// configured one: once learned, and only when the user configured no harmonic correction (a
    /// calibration given explicitly is kept). `None` means: use the configured heading.
    pub fn learned_heading(&self, hx: f64, hy: f64) -> Option<f64> {
        if self.configured != [0.0; 5] {
            return None;
        }
        self.online.as_ref()?.heading(hx, hy)
    }

    /// Records a magnetometer sample at `t`: its levelled field and the filter's yaw then.
    pub fn on_mag(&mut self, t: f64, hx: f64, hy: f64, yaw: f64) {
        self.last_mag = Some(MagSample { t, field: MagField::Levelled { hx, hy, yaw } });
    }

    /// [`on_mag`](Self::on_mag) of the field `(n, e)` in the estimated NED frame, the body x axis
    /// then having the north and east components `(x_n, x_e)` ([`level_into_heading`]).
    pub fn on_mag_ned(&mut self, t: f64, n: f64, e: f64, x_n: f64, x_e: f64) {
        self.last_mag = Some(MagSample { t, field: MagField::Ned { n, e, x_n, x_e } });
    }

    /// A GPS course fix at `t` that is a heading (rad, true), with the filter's yaw now. Updates
    /// the online calibration and the verdict; returns true when the magnetometer has just become
    /// distrusted (the filter should then take its heading from the course).
    pub fn on_course(&mut self, t: f64, course: f64, yaw: f64) -> bool {
        let dt_fix = t - self.last_fix_t;
        self.last_fix_t = t;
        let Some(m) = self.last_mag.filter(|m| t >= m.t && t - m.t <= MAX_MAG_AGE) else { return false };
        let (hx, hy, mag_yaw) = m.field.levelled();
        // The course carried back to the sample's time by the filter's own yaw change.
        let psi = wrap_pi(course - wrap_pi(yaw - mag_yaw));
        if let Some(o) = self.online.as_mut() {
            o.update(hx, hy, psi);
        }
        if !self.s.mag_course_check {
            return false;
        }
        let learned = self.learned_in_use();
        if learned != self.judging_learned {
            // A new heading model must prove itself: the disagreement of the old one is not its.
            self.judging_learned = learned;
            self.fixes = 0;
            self.mean_sq = 0.0;
        }
        let Some(h) = self.heading(hx, hy) else { return false };
        let d = wrap_pi(h - psi);
        // Exponential window in time, not in fixes, so that the verdict does not depend on the
        // GPS rate; the first fixes are averaged evenly.
        let decay = if dt_fix.is_finite() && dt_fix > 0.0 { exp(-dt_fix / self.s.mag_course_tau) } else { 1.0 };
        self.fixes = self.fixes.saturating_add(1);
        let w = (1.0 / f64::from(self.fixes)).max(1.0 - decay);
        self.mean_sq += w * (d * d - self.mean_sq);
        if self.fixes < self.s.mag_course_min_fixes {
            return false;
        }
        let rms = sqrt(self.mean_sq);
        let was = self.trust;
        self.trust = match self.trust {
            MagTrust::Distrusted if rms < self.s.mag_course_trust_rms => MagTrust::Trusted,
            MagTrust::Distrusted => MagTrust::Distrusted,
            _ if rms > self.s.mag_course_max_rms => MagTrust::Distrusted,
            _ => MagTrust::Trusted,
        };
        self.trust == MagTrust::Distrusted && was != MagTrust::Distrusted
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use core::f64::consts::PI;

    const DEG: f64 = PI / 180.0;
    /// Earth's horizontal field (uT) and declination of the tests.
    const H: f64 = 20.0;
    const DECL: f64 = 5.0 * DEG;

    /// A level vehicle's magnetometer: the earth's horizontal field at heading `psi` through a
    /// soft-iron matrix `a` plus the hard iron `b`, in the levelled body frame.
    fn levelled(psi: f64, a: [[f64; 2]; 2], b: [f64; 2]) -> (f64, f64) {
        let (x, y) = (H * libm::cos(DECL), H * libm::sin(DECL));
        let (c, s) = (libm::cos(psi), libm::sin(psi));
        let (u, v) = (x * c + y * s, -x * s + y * c);
        (a[0][0] * u + a[0][1] * v + b[0], a[1][0] * u + a[1][1] * v + b[1])
    }

    const IDENTITY: [[f64; 2]; 2] = [[1.0, 0.0], [0.0, 1.0]];

    /// Drives for `seconds` from heading `psi0` turning at `rate` rad/s: magnetometer at 10 Hz,
    /// a course fix (the true heading) every second. Returns the heading at the end and how many
    /// times the magnetometer became distrusted.
    fn drive(src: &mut HeadingSources, psi0: f64, seconds: usize, rate: f64, a: [[f64; 2]; 2], b: [f64; 2]) -> (f64, usize) {
        let mut events = 0;
        let mut yaw = psi0;
        for k in 0..seconds * 10 {
            let t = k as f64 * 0.1;
            yaw = wrap_pi(psi0 + rate * t);
            let (hx, hy) = levelled(yaw, a, b);
            src.on_mag(t, hx, hy, yaw);
            if k % 10 == 9 {
                let later = wrap_pi(yaw + rate * 0.05);
                events += usize::from(src.on_course(t + 0.05, later, later));
            }
        }
        (yaw, events)
    }

    fn max_heading_error(src: &HeadingSources, a: [[f64; 2]; 2], b: [f64; 2]) -> f64 {
        (0..72)
            .map(|k| {
                let psi = wrap_pi(k as f64 * 5.0 * DEG);
                let (hx, hy) = levelled(psi, a, b);
                wrap_pi(src.heading(hx, hy).unwrap() - psi).abs()
            })
            .fold(0.0, f64::max)
    }

    #[test]
    fn a_hard_iron_twice_the_field_is_distrusted_once_then_learned() {
        let b = [1.6 * H, -1.2 * H];
        let mut src = HeadingSources::new(HeadingSourceSettings::default(), [0.0; 5], DECL);
        // Straight on: the configured heading is tens of degrees off, reported once.
        let (psi, events) = drive(&mut src, 0.3, 30, 0.0, IDENTITY, b);
        assert_eq!((src.trust(), events), (MagTrust::Distrusted, 1));
        assert!(!src.mag_usable() && src.level_field().is_none());
        // Two full circles: the level model is learned, its heading agrees, trust returns.
        drive(&mut src, psi, 130, 0.1, IDENTITY, b);
        let fit = src.level_field().expect("level model published");
        assert!((fit.offset[0] - b[0]).abs() < 0.01 && (fit.offset[1] - b[1]).abs() < 0.01, "{fit:?}");
        assert!(max_heading_error(&src, IDENTITY, b) < 0.01 * DEG);
        assert_eq!(src.trust(), MagTrust::Trusted, "rms {:?}", src.disagreement_rms());
    }

    #[test]
    fn soft_iron_is_left_to_the_harmonic_stage() {
        let a = [[1.15, 0.08], [0.08, 0.9]];
        let b = [8.0, -5.0];
        let mut level_only = HeadingSources::new(HeadingSourceSettings::default(), [0.0; 5], DECL);
        drive(&mut level_only, 0.0, 70, 0.1, a, b);
        let before = max_heading_error(&level_only, a, b);
        let mut src = HeadingSources::new(HeadingSourceSettings::default(), [0.0; 5], DECL);
        drive(&mut src, 0.0, 600, 0.1, a, b);
        assert!(src.harmonic().is_some());
        let after = max_heading_error(&src, a, b);
        assert!(before > 3.0 * DEG && after < 0.3 * before, "level only {before}, with harmonic {after}");
    }

    #[test]
    fn a_good_magnetometer_is_trusted_with_its_configured_declination() {
        let mut src = HeadingSources::new(HeadingSourceSettings { online_harmonic: false, ..Default::default() }, [0.0; 5], DECL);
        let (_, events) = drive(&mut src, 0.0, 60, 0.05, IDENTITY, [0.0; 2]);
        assert_eq!((src.trust(), events), (MagTrust::Trusted, 0));
        assert!(src.disagreement_rms().unwrap() < 1e-9);
        assert!(max_heading_error(&src, IDENTITY, [0.0; 2]) < 1e-9);
    }

    #[test]
    fn no_verdict_before_enough_fixes_nor_without_a_recent_sample() {
        let s = HeadingSourceSettings::default();
        let mut src = HeadingSources::new(s, [0.0; 5], 0.0);
        drive(&mut src, 0.0, s.mag_course_min_fixes as usize - 1, 0.0, IDENTITY, [H, 0.0]);
        assert_eq!(src.trust(), MagTrust::Unproven);
        let mut stale = HeadingSources::new(s, [0.0; 5], 0.0);
        stale.on_mag(0.0, H, 0.0, 0.0);
        for k in 0..30 {
            assert!(!stale.on_course(2.0 + k as f64, 1.0, 0.0));
        }
        assert_eq!((stale.trust(), stale.disagreement_rms()), (MagTrust::Unproven, None));
    }

    #[test]
    fn the_verdict_does_not_depend_on_the_gps_rate() {
        // A disagreement growing from 10° by 1° every 10 s, fixes at 1 Hz and at 5 Hz.
        let verdict_time = |fix_dt: f64| {
            let s = HeadingSourceSettings { online_harmonic: false, mag_course_min_fixes: 3, ..Default::default() };
            let mut src = HeadingSources::new(s, [0.0; 5], 0.0);
            let mut t = 0.0;
            while t < 600.0 {
                let err = (10.0 + t / 10.0) * DEG;
                src.on_mag(t, H * libm::cos(err), -H * libm::sin(err), 0.0);
                if src.on_course(t, 0.0, 0.0) {
                    return t;
                }
                t += fix_dt;
            }
            f64::INFINITY
        };
        let (slow, fast) = (verdict_time(1.0), verdict_time(0.2));
        assert!(slow.is_finite() && (slow - fast).abs() < 3.0, "{slow} s at 1 Hz, {fast} s at 5 Hz");
    }

    #[test]
    fn settings_are_checked() {
        let bad = HeadingSourceSettings { mag_course_trust_rms: 0.5, mag_course_max_rms: 0.2, ..Default::default() };
        assert!(bad.validate().unwrap_err().contains("mag_course_trust_rms"));
        assert!(HeadingSourceSettings { mag_course_tau: 0.0, ..Default::default() }.validate().is_err());
        assert!(HeadingSourceSettings::default().validate().is_ok());
    }
}
