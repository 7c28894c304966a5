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

use crate::math::real::Real;
use nalgebra::Vector3;

use crate::aiding::disturbance::MagMonitor;
use crate::calib::hard_iron::{ExpectedField, HardIronFit, HardIronState, OnlineHardIron, Publication};
use crate::calib::harmonic::{harmonic_apply, RlsStatus};
use crate::calib::online::{LevelField, OnlineCalibration, OnlineState};
use crate::math::fmath::{asin, atan2, cos, exp, sin, sqrt};
use crate::math::rotation::wrap_pi;

/// Settings of the magnetometer-against-course judgement and of the online harmonic calibration.
// The C interface (crates/ffi) hands this type to C as it is: hence a C layout.
#[repr(C)]
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct HeadingSourceSettings {
    /// Judge the magnetometer against the GPS course where the course is a heading.
    pub mag_course_check: bool,
    /// Time constant of the running mean square of the magnetic-minus-course heading, s.
    pub mag_course_tau: Real,
    /// The magnetometer is distrusted when the RMS magnetic-minus-course heading exceeds this, rad.
    pub mag_course_max_rms: Real,
    /// A distrusted magnetometer is trusted again when the RMS falls below this, rad (below
    /// `mag_course_max_rms`: the gap keeps a borderline magnetometer from switching on every fix).
    pub mag_course_trust_rms: Real,
    /// Course fixes compared before a first verdict (and again after the correction changes).
    pub mag_course_min_fixes: u32,
    /// Learn the magnetometer's calibration online against the GPS course: the level field model
    /// (horizontal hard iron and the field's direction), then the harmonic deviation of its heading.
    pub online_harmonic: bool,
    /// Learn the magnetometer's hard iron from the turns, without a heading reference
    /// ([`OnlineHardIron`]), and correct the field by it once published: for a vehicle whose
    /// course is not its heading, where the course-based calibration has nothing to learn against.
    pub online_hard_iron: bool,
    /// With `online_hard_iron`: leave the magnetometer out of the heading until the hard iron is
    /// published (a vehicle whose heading comes from GPS meanwhile, an aircraft's track).
    pub mag_wait_for_hard_iron: bool,
    /// The world model's field norm in the magnetometer's unit (0: unknown): a learned hard iron
    /// must leave a field within a quarter of it, and its vertical part is the fit's prior.
    pub expected_field_norm: Real,
    /// The world model's dip, rad (down positive), with `expected_field_norm`.
    pub expected_field_dip: Real,
    /// Correlation time of what the hard-iron fit leaves in the field (a switched load, soft
    /// iron, anomalies), s: the magnetic heading's noise density is at least the fit's RMS
    /// residual over the horizontal field times `√(2 τ)`, so that a magnetometer corrected only
    /// so far is weighted by what its correction leaves (0: by `heading_noise` alone).
    pub hard_iron_error_tau: Real,
}

impl Default for HeadingSourceSettings {
    fn default() -> Self {
        let deg = crate::math::real::consts::PI / 180.0;
        Self {
            mag_course_check: true,
            mag_course_tau: 30.0,
            mag_course_max_rms: 15.0 * deg,
            mag_course_trust_rms: 8.0 * deg,
            mag_course_min_fixes: 10,
            online_harmonic: true,
            online_hard_iron: false,
            mag_wait_for_hard_iron: false,
            expected_field_norm: 0.0,
            expected_field_dip: 0.0,
            hard_iron_error_tau: 0.0,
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
            &[
                (self.expected_field_norm, "expected_field_norm must be non-negative (0: unknown)"),
                (self.hard_iron_error_tau, "hard_iron_error_tau must be non-negative (s)"),
            ],
        )?;
        if !(self.expected_field_dip.abs() <= crate::math::real::consts::FRAC_PI_2) {
            return Err("expected_field_dip must be within ±π/2 (rad)");
        }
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
    t: Real,
    field: MagField,
}

/// A magnetometer sample's field as a filter has it.
#[derive(Clone, Copy, Debug)]
enum MagField {
    /// Levelled (tilt-compensated), forward and right, with the filter's yaw when it was
    /// measured (rad), which carries the course back to the sample's time.
    Levelled { hx: Real, hy: Real, yaw: Real },
    /// North and east in the estimated NED frame, with the north and east components of the body
    /// x axis then: levelled only if a course fix comes to compare it with
    /// ([`level_into_heading`]), which saves a filter without GPS an arctangent, a sine and a
    /// cosine per sample.
    Ned { n: Real, e: Real, x_n: Real, x_e: Real },
}

impl MagField {
    /// `(hx, hy, yaw)`: the levelled field and the yaw.
    fn levelled(self) -> (Real, Real, Real) {
        match self {
            MagField::Levelled { hx, hy, yaw } => (hx, hy, yaw),
            MagField::Ned { n, e, x_n, x_e } => level_into_heading(n, e, x_n, x_e),
        }
    }
}

/// The horizontal field `(n, e)` (NED) in the heading frame (forward, right) of a body whose x
/// axis has the north and east components `(x_n, x_e)`: `(hx, hy, yaw)`, the yaw that heading (rad).
#[inline]
pub fn level_into_heading(n: Real, e: Real, x_n: Real, x_e: Real) -> (Real, Real, Real) {
    let yaw = atan2(x_e, x_n);
    let (sy, cy) = (sin(yaw), cos(yaw));
    (n * cy + e * sy, -n * sy + e * cy, yaw)
}

/// Verdict on the magnetometer and its online calibration; one per filter.
#[derive(Clone, Copy, Debug)]
pub struct HeadingSources {
    s: HeadingSourceSettings,
    /// The heading correction and declination configured by the user, rad.
    configured: [Real; 5],
    declination: Real,
    online: Option<OnlineCalibration>,
    hard_iron: Option<OnlineHardIron>,
    /// The raw field against the world model while no hard iron is published: running mean
    /// squares of the relative norm error and of the dip error (rad²), the time they cover (s),
    /// and the last sample's time.
    raw_check: [Real; 3],
    raw_check_t: Real,
    last_mag: Option<MagSample>,
    last_fix_t: Real,
    mean_sq: Real,
    fixes: u32,
    trust: MagTrust,
    /// Whether the disagreement statistics describe the learned heading (not the configured one).
    judging_learned: bool,
}

/// While waiting for its hard iron, a magnetometer whose raw field agrees with the world
/// model over the last this many seconds (s; since the first sample, until then), in RMS within [`RAW_NORM_TOL`] in relative norm and [`RAW_DIP_TOL`]
/// (rad) in dip, is used as it is: a hard iron of a tenth of the field or more shows in the norm
/// as the vehicle turns.
const RAW_CHECK_TAU: Real = 10.0;
const RAW_NORM_TOL: Real = 0.05;
const RAW_DIP_TOL: Real = 0.05;

/// A magnetometer sample older than this (s) at a course fix is not compared with it: the yaw
/// carried over the interval would add the gyro's drift to the disagreement.
const MAX_MAG_AGE: Real = 1.0;

impl HeadingSources {
    /// `configured` is the harmonic correction set by the user (zeros for none) and `declination`
    /// (rad, east positive) the one that turns magnetic into true heading; both are used until the
    /// online calibration has learned its own.
    pub fn new(s: HeadingSourceSettings, configured: [Real; 5], declination: Real) -> Self {
        Self {
            s,
            configured,
            declination,
            online: if s.online_harmonic { OnlineCalibration::new() } else { None },
            hard_iron: s.online_hard_iron.then(|| {
                OnlineHardIron::new((s.expected_field_norm > 0.0).then_some(ExpectedField { norm: s.expected_field_norm, dip: s.expected_field_dip }))
            }),
            raw_check: [0.0; 3],
            raw_check_t: Real::NAN,
            last_mag: None,
            last_fix_t: Real::NAN,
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

    /// Whether the magnetometer may be used for heading now: not refuted by the course, and not
    /// waiting for its hard iron (`mag_wait_for_hard_iron`).
    pub fn mag_usable(&self) -> bool {
        self.trust != MagTrust::Distrusted && !self.waiting_for_hard_iron()
    }

    fn waiting_for_hard_iron(&self) -> bool {
        self.s.mag_wait_for_hard_iron && self.hard_iron.as_ref().is_some_and(|h| h.fit().is_none()) && !self.raw_field_agrees()
    }

    /// Whether the raw field has agreed with the world model's (norm and dip) over the last
    /// [`RAW_CHECK_TAU`] s: a magnetometer without a hard iron to speak of, usable as it is.
    fn raw_field_agrees(&self) -> bool {
        let [norm_sq, dip_sq, _] = self.raw_check;
        self.s.expected_field_norm > 0.0 && self.raw_check_t.is_finite() && norm_sq < RAW_NORM_TOL * RAW_NORM_TOL && dip_sq < RAW_DIP_TOL * RAW_DIP_TOL
    }

    /// Takes a raw field sample into the world-model check.
    fn check_raw(&mut self, t: Real, mag: &Vector3<Real>, down: &Vector3<Real>) {
        let norm = mag.norm();
        if !(self.s.expected_field_norm > 0.0 && norm > 0.0) {
            return;
        }
        let dt = if t > self.raw_check_t { t - self.raw_check_t } else { 0.0 };
        self.raw_check_t = t;
        let e_norm = norm / self.s.expected_field_norm - 1.0;
        let e_dip = asin((down.dot(mag) / norm).clamp(-1.0, 1.0)) - self.s.expected_field_dip;
        let seen = self.raw_check[2];
        // Evenly averaged over the first RAW_CHECK_TAU s (from the first sample on, so that a
        // field that agrees at once starts the heading at once), exponentially after.
        let w = if seen + dt > 0.0 { (dt / (seen + dt)).max(dt / (RAW_CHECK_TAU + dt)) } else { 1.0 };
        self.raw_check[0] += w * (e_norm * e_norm - self.raw_check[0]);
        self.raw_check[1] += w * (e_dip * e_dip - self.raw_check[1]);
        self.raw_check[2] = seen + dt;
    }

    /// Takes a raw field sample `mag` (body) at `t` into the hard-iron fit, with the down
    /// direction `down` (unit, body) and the body rate `rate` (rad/s, bias-corrected), and returns it
    /// corrected by the published hard iron, with whether one was published (the filter then
    /// sets its field monitor's reference to the field it leaves, [`Self::hard_iron_field`]; after
    /// the first, where the magnetometer waited for it, it restarts its heading from the
    /// corrected field), or [`Publication::Refuted`] when the raw field, used meanwhile, has just
    /// stopped agreeing with the world model (the filter then restarts its heading from GPS).
    fn take_mag(&mut self, t: Real, mag: &Vector3<Real>, down: &Vector3<Real>, rate: &Vector3<Real>) -> (Vector3<Real>, Publication) {
        let was_waiting = self.waiting_for_hard_iron();
        if self.hard_iron.as_ref().is_some_and(|h| h.fit().is_none()) {
            self.check_raw(t, mag, down);
        }
        let Some(h) = self.hard_iron.as_mut() else { return (*mag, Publication::None) };
        let published = h.update(t, mag, down, down.dot(rate));
        let corrected = h.correct(mag);
        let published = match published {
            // A magnetometer in use meanwhile keeps its heading.
            Publication::First if !was_waiting => Publication::Updated,
            // The raw field stopped agreeing with the world model as the vehicle turned: the
            // heading it gave is refuted.
            Publication::None if !was_waiting && self.waiting_for_hard_iron() => Publication::Refuted,
            p => p,
        };
        (corrected, published)
    }

    /// [`Self::take_mag`] with what a filter does about a publication: the field `monitor`'s
    /// reference becomes the field the learned hard iron leaves (not the uncorrected one), a
    /// refuted raw field clears `heading_set` (the next GPS fix restarts the heading from the
    /// track). Returns the corrected field and whether the filter is to restart its heading from
    /// it (the first hard iron, which the magnetometer waited for).
    pub fn correct_mag(&mut self, t: Real, mag: &Vector3<Real>, down: &Vector3<Real>, rate: &Vector3<Real>, monitor: &mut MagMonitor, heading_set: &mut bool) -> (Vector3<Real>, bool) {
        let (corrected, published) = self.take_mag(t, mag, down, rate);
        if published == Publication::Refuted {
            *heading_set = false;
        }
        if let Some((norm, dip)) = self.hard_iron_field().filter(|_| matches!(published, Publication::First | Publication::Updated)) {
            monitor.set_reference(norm, dip);
        }
        (corrected, published == Publication::First)
    }

    /// `mag` corrected by the published hard iron, without taking it into the fit.
    pub fn corrected(&self, mag: &Vector3<Real>) -> Vector3<Real> {
        self.hard_iron.as_ref().map_or(*mag, |h| h.correct(mag))
    }

    /// The published hard iron.
    pub fn hard_iron(&self) -> Option<HardIronFit> {
        self.hard_iron.as_ref().and_then(|h| h.fit())
    }

    /// The magnetic heading's noise density (rad·√s) to use, given the configured one: at least
    /// what the published hard-iron correction leaves (`hard_iron_error_tau`).
    pub fn mag_heading_noise(&self, configured: Real) -> Real {
        match self.hard_iron() {
            Some(f) if self.s.hard_iron_error_tau > 0.0 => {
                let horizontal = sqrt((f.norm * f.norm - f.vertical * f.vertical).max(0.0));
                let floor = f.rms / horizontal.max(1e-9 * f.norm) * sqrt(2.0 * self.s.hard_iron_error_tau);
                configured.max(floor)
            }
            _ => configured,
        }
    }

    /// Norm and dip (rad) of the field the published hard iron leaves.
    pub fn hard_iron_field(&self) -> Option<(Real, Real)> {
        let f = self.hard_iron()?;
        let horizontal = sqrt((f.norm * f.norm - f.vertical * f.vertical).max(0.0));
        Some((f.norm, atan2(f.vertical, horizontal)))
    }

    /// What the hard-iron fit has seen and learned, `None` when it is off.
    pub fn hard_iron_state(&self) -> Option<HardIronState> {
        self.hard_iron.as_ref().map(|h| h.state())
    }

    /// The learned level field model, once published.
    pub fn level_field(&self) -> Option<LevelField> {
        self.online.as_ref().and_then(|o| o.level_field())
    }

    /// The learned harmonic coefficients `[A, B, C, D, E]` (rad) of the level model's heading.
    pub fn harmonic(&self) -> Option<[Real; 5]> {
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
    pub fn disagreement_rms(&self) -> Option<Real> {
        (self.fixes > 0).then(|| sqrt(self.mean_sq))
    }

    /// True heading (rad) of the levelled field `(hx, hy)`: the online calibration's once it has
    /// one, else the configured correction and declination; `None` when the learned model leaves
    /// no field to point with.
    pub fn heading(&self, hx: Real, hy: Real) -> Option<Real> {
        match self.online.as_ref().filter(|o| o.level_field().is_some() && self.configured == [0.0; 5]) {
            Some(o) => o.heading(hx, hy),
            None => Some(wrap_pi(harmonic_apply(&self.configured, atan2(-hy, hx)) + self.declination)),
        }
    }

    /// The online calibration's heading (rad) of the levelled field, where it replaces the
    /// configured one: once learned, and only when the user configured no harmonic correction (a
    /// calibration given explicitly is kept). `None` means: use the configured heading.
    pub fn learned_heading(&self, hx: Real, hy: Real) -> Option<Real> {
        if self.configured != [0.0; 5] {
            return None;
        }
        self.online.as_ref()?.heading(hx, hy)
    }

    /// Records a magnetometer sample at `t`: its levelled field and the filter's yaw then.
    pub fn on_mag(&mut self, t: Real, hx: Real, hy: Real, yaw: Real) {
        self.last_mag = Some(MagSample { t, field: MagField::Levelled { hx, hy, yaw } });
    }

    /// [`on_mag`](Self::on_mag) of the field `(n, e)` in the estimated NED frame, the body x axis
    /// then having the north and east components `(x_n, x_e)` ([`level_into_heading`]).
    pub fn on_mag_ned(&mut self, t: Real, n: Real, e: Real, x_n: Real, x_e: Real) {
        self.last_mag = Some(MagSample { t, field: MagField::Ned { n, e, x_n, x_e } });
    }

    /// A GPS course fix at `t` that is a heading (rad, true), with the filter's yaw now. Updates
    /// the online calibration and the verdict; returns true when the magnetometer has just become
    /// distrusted (the filter should then take its heading from the course).
    pub fn on_course(&mut self, t: Real, course: Real, yaw: Real) -> bool {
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
        let w = (1.0 / (self.fixes as Real)).max(1.0 - decay);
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
    use crate::math::real::consts::PI;

    const DEG: Real = PI / 180.0;
    /// Earth's horizontal field (uT) and declination of the tests.
    const H: Real = 20.0;
    const DECL: Real = 5.0 * DEG;

    /// A level vehicle's magnetometer: the earth's horizontal field at heading `psi` through a
    /// soft-iron matrix `a` plus the hard iron `b`, in the levelled body frame.
    fn levelled(psi: Real, a: [[Real; 2]; 2], b: [Real; 2]) -> (Real, Real) {
        let (x, y) = (H * libm::Libm::<Real>::cos(DECL), H * libm::Libm::<Real>::sin(DECL));
        let (c, s) = (libm::Libm::<Real>::cos(psi), libm::Libm::<Real>::sin(psi));
        let (u, v) = (x * c + y * s, -x * s + y * c);
        (a[0][0] * u + a[0][1] * v + b[0], a[1][0] * u + a[1][1] * v + b[1])
    }

    const IDENTITY: [[Real; 2]; 2] = [[1.0, 0.0], [0.0, 1.0]];

    /// Drives for `seconds` from heading `psi0` turning at `rate` rad/s: magnetometer at 10 Hz,
    /// a course fix (the true heading) every second. Returns the heading at the end and how many
    /// times the magnetometer became distrusted.
    fn drive(src: &mut HeadingSources, psi0: Real, seconds: usize, rate: Real, a: [[Real; 2]; 2], b: [Real; 2]) -> (Real, usize) {
        let mut events = 0;
        let mut yaw = psi0;
        for k in 0..seconds * 10 {
            let t = k as Real * 0.1;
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

    fn max_heading_error(src: &HeadingSources, a: [[Real; 2]; 2], b: [Real; 2]) -> Real {
        (0..72)
            .map(|k| {
                let psi = wrap_pi(k as Real * 5.0 * DEG);
                let (hx, hy) = levelled(psi, a, b);
                wrap_pi(src.heading(hx, hy).unwrap() - psi).abs()
            })
            .fold(0.0, Real::max)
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
    fn a_field_as_disturbed_as_it_is_strong_is_not_published() {
        // Two circles with anomalies of the field's own size along the way (a deterministic
        // scatter of up to H on each axis): every sector is driven, but each sample's heading
        // would be tens of degrees off, so the level model stays unpublished and says why.
        use crate::calib::online::MIN_FIELD_TO_SCATTER;
        let b = [1.5 * H, 0.5 * H];
        let mut src = HeadingSources::new(HeadingSourceSettings::default(), [0.0; 5], DECL);
        for k in 0..1300 {
            let t = k as Real * 0.1;
            let yaw = wrap_pi(0.1 * t);
            let (hx, hy) = levelled(yaw, IDENTITY, b);
            let kf = k as Real;
            src.on_mag(t, hx + H * libm::Libm::<Real>::sin(1.7 * kf), hy + H * libm::Libm::<Real>::cos(2.3 * kf), yaw);
            if k % 10 == 9 {
                let later = wrap_pi(yaw + 0.1 * 0.05);
                src.on_course(t + 0.05, later, later);
            }
        }
        let st = src.online_state().unwrap();
        let ratio = st.field_to_scatter.expect("a fit was made");
        assert!(st.excitation.sectors == 12 && st.level_field.is_none(), "{st:?}");
        assert!(ratio > 0.5 && ratio < MIN_FIELD_TO_SCATTER, "{ratio}");
        // The same drive without the anomalies is published, its fit exact.
        let mut clean = HeadingSources::new(HeadingSourceSettings::default(), [0.0; 5], DECL);
        drive(&mut clean, 0.0, 130, 0.1, IDENTITY, b);
        let st = clean.online_state().unwrap();
        assert!(st.level_field.is_some() && st.field_to_scatter.unwrap() > 100.0, "{st:?}");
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
            assert!(!stale.on_course(2.0 + k as Real, 1.0, 0.0));
        }
        assert_eq!((stale.trust(), stale.disagreement_rms()), (MagTrust::Unproven, None));
    }

    #[test]
    fn the_verdict_does_not_depend_on_the_gps_rate() {
        // A disagreement growing from 10° by 1° every 10 s, fixes at 1 Hz and at 5 Hz.
        let verdict_time = |fix_dt: Real| {
            let s = HeadingSourceSettings { online_harmonic: false, mag_course_min_fixes: 3, ..Default::default() };
            let mut src = HeadingSources::new(s, [0.0; 5], 0.0);
            let mut t = 0.0;
            while t < 600.0 {
                let err = (10.0 + t / 10.0) * DEG;
                src.on_mag(t, H * libm::Libm::<Real>::cos(err), -H * libm::Libm::<Real>::sin(err), 0.0);
                if src.on_course(t, 0.0, 0.0) {
                    return t;
                }
                t += fix_dt;
            }
            Real::INFINITY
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
