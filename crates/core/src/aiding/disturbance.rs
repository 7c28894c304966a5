//! Disturbance handling for the error-state estimators ([`crate::filter::error_state`]): rest detection (which
//! feeds the gyro-bias estimate), the timeout of acceleration rejection, magnetic disturbance
//! rejection against a learned field reference, and a chi-square gate that recovers after a
//! timeout. Every threshold is a setting of [`DisturbanceSettings`] with its unit; all state is
//! fixed-size, nothing allocates.

use crate::math::real::Real;
use nalgebra::Vector3;

use crate::math::fmath::{fabs, sqrt};
use crate::model::noise::SampleBlock;

/// Thresholds and time constants of the disturbance handling.
// The C interface (crates/ffi) hands this type to C as it is: hence a C layout.
#[repr(C)]
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct DisturbanceSettings {
    /// Detect rest and then measure the gyro bias directly.
    pub rest_detection: bool,
    /// At rest the low-passed gyro reading stays below this norm, rad/s.
    pub rest_gyro: Real,
    /// ... and the specific force, averaged over [`crate::model::noise::JUDGED_SPAN`], within
    /// this distance of its low-passed value, m/s^2.
    pub rest_accel: Real,
    /// ... for at least this long, s.
    pub rest_time: Real,
    /// Time constant of the low-pass filters of rest detection, s.
    pub rest_filter_tau: Real,
    /// Noise density of the bias measurement at rest (the low-passed gyro, one per IMU sample),
    /// rad/s·√s: a sample `Δ` s after the previous has the standard deviation
    /// `rest_bias_noise / √Δ`.
    pub rest_bias_noise: Real,
    /// After the accelerometer has been rejected (`| |f| − g |` above `accel_reject`) for this
    /// long, s, it is used again (with its inflated noise): a sustained acceleration must not
    /// leave the tilt to the gyro for ever.
    pub accel_recover_time: Real,
    /// Reject magnetometer samples whose norm or dip angle disagrees with the learned field.
    pub mag_rejection: bool,
    /// Largest relative deviation of the field norm from the reference, dimensionless.
    pub mag_norm_tol: Real,
    /// Largest deviation of the dip angle from the reference, rad.
    pub mag_dip_tol: Real,
    /// Time constant with which the reference follows accepted samples, s.
    pub mag_ref_tau: Real,
    /// A different field that stays consistent (within the same tolerances) for this long
    /// while the sensor turns faster than `mag_new_min_gyro`, s, becomes the new reference (a
    /// changed homogeneous environment). Counting only turning time tests the new field over
    /// many orientations: a magnet attached to the sensor, whose sum with the earth's field
    /// changes norm and dip as the sensor turns, is never accepted.
    pub mag_accept_time: Real,
    /// Turn rate above which the time of a candidate field counts, rad/s.
    pub mag_new_min_gyro: Real,
    /// After a disturbance the field must agree with the reference for this long, s, before
    /// it is used again: samples that agree by chance amid a disturbance are not used.
    pub mag_undisturbed_time: Real,
    /// Time constant of a low-pass of the NED field before its norm and dip are judged, s (0:
    /// each sample alone). The NED field of an undisturbed sensor is constant however it turns,
    /// so averaging removes the sensor noise and lets the tolerances be a few times tighter.
    pub mag_lp_tau: Real,
}

impl Default for DisturbanceSettings {
    fn default() -> Self {
        Self {
            rest_detection: true,
            rest_gyro: 0.05,
            rest_accel: 0.5,
            rest_time: 1.5,
            rest_filter_tau: 0.5,
            rest_bias_noise: 0.001, // 0.01 rad/s per sample at 100 Hz
            accel_recover_time: 5.0,
            mag_rejection: true,
            mag_norm_tol: 0.1,
            mag_dip_tol: 0.1,
            mag_ref_tau: 30.0,
            mag_accept_time: 10.0,
            mag_new_min_gyro: 0.35,
            mag_undisturbed_time: 0.5,
            mag_lp_tau: 0.0,
        }
    }
}

impl DisturbanceSettings {
    /// Checks every value, naming the first invalid one.
    pub fn validate(&self) -> Result<(), &'static str> {
        let positive = [
            (self.rest_gyro, "rest_gyro must be positive (rad/s)"),
            (self.rest_accel, "rest_accel must be positive (m/s^2)"),
            (self.rest_filter_tau, "rest_filter_tau must be positive (s)"),
            (self.rest_bias_noise, "rest_bias_noise must be positive (rad/s·√s)"),
            (self.mag_norm_tol, "mag_norm_tol must be positive"),
            (self.mag_dip_tol, "mag_dip_tol must be positive (rad)"),
            (self.mag_ref_tau, "mag_ref_tau must be positive (s)"),
        ];
        let non_negative = [
            (self.rest_time, "rest_time must be non-negative (s)"),
            (self.accel_recover_time, "accel_recover_time must be non-negative (s)"),
            (self.mag_accept_time, "mag_accept_time must be non-negative (s)"),
            (self.mag_new_min_gyro, "mag_new_min_gyro must be non-negative (rad/s)"),
            (self.mag_undisturbed_time, "mag_undisturbed_time must be non-negative (s)"),
            (self.mag_lp_tau, "mag_lp_tau must be non-negative (s)"),
        ];
        crate::ranges::check_ranges(&positive, &non_negative)
    }
}

/// Weight of a new sample in a first-order low-pass with time constant `tau` after `dt`.
#[inline]
fn lowpass_weight(dt: Real, tau: Real) -> Real {
    (dt / (tau + dt)).clamp(0.0, 1.0)
}

/// Rest detection on low-passed gyro and accelerometer readings.
#[derive(Clone, Copy, Debug, Default)]
pub struct RestDetector {
    gyro_lp: Vector3<Real>,
    accel_lp: Vector3<Real>,
    started: bool,
    /// Start of the current still period, s (NaN while moving).
    still_since: Real,
    /// The specific force gathered over the judged span, and whether the last span's mean was
    /// within `rest_accel` of the low-passed value.
    accel_block: SampleBlock,
    accel_still: bool,
}

impl RestDetector {
    /// Adds one IMU sample (rad/s, m/s^2) taken `dt` s after the previous one; returns the
    /// low-passed gyro reading (rad/s, the bias plus noise) once the sensor has been still for
    /// `rest_time`.
    pub fn update(&mut self, s: &DisturbanceSettings, t: Real, dt: Real, gyro: &Vector3<Real>, accel: &Vector3<Real>) -> Option<Vector3<Real>> {
        if !self.started {
            *self = Self { gyro_lp: *gyro, accel_lp: *accel, started: true, still_since: t, accel_block: SampleBlock::default(), accel_still: true };
        }
        let k = lowpass_weight(dt, s.rest_filter_tau);
        self.gyro_lp += (gyro - self.gyro_lp) * k;
        self.accel_lp += (accel - self.accel_lp) * k;
        if let Some((mean, _)) = self.accel_block.add([accel[0], accel[1], accel[2]], dt) {
            self.accel_still = (Vector3::from(mean) - self.accel_lp).norm_squared() < s.rest_accel * s.rest_accel;
        }
        let still = self.gyro_lp.norm_squared() < s.rest_gyro * s.rest_gyro && self.accel_still;
        if !still {
            self.still_since = Real::NAN;
            return None;
        }
        if self.still_since.is_nan() {
            self.still_since = t;
        }
        (t - self.still_since >= s.rest_time).then_some(self.gyro_lp)
    }
}

/// The accelerometer's rejection with recovery: rejected while its deviation from gravity is
/// above the bound, unless that has lasted `accel_recover_time`.
#[derive(Clone, Copy, Debug, Default)]
pub struct AccelRejection {
    rejected_since: Option<Real>,
}

impl AccelRejection {
    /// Whether a sample at `t` whose `| |f| − g |` is `dev` (m/s^2) is used.
    pub fn accept(&mut self, s: &DisturbanceSettings, t: Real, dev: Real, bound: Real) -> bool {
        if dev <= bound {
            self.rejected_since = None;
            return true;
        }
        let since = *self.rejected_since.get_or_insert(t);
        t - since >= s.accel_recover_time
    }
}

/// A field reference: norm (any consistent unit) and dip angle (rad, positive down).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
struct Field {
    norm: Real,
    dip: Real,
}

impl Field {
    fn matches(&self, s: &DisturbanceSettings, other: &Field) -> bool {
        fabs(other.norm / self.norm - 1.0) <= s.mag_norm_tol && fabs(other.dip - self.dip) <= s.mag_dip_tol
    }

    fn follow(&mut self, other: &Field, k: Real) {
        self.norm += (other.norm - self.norm) * k;
        self.dip += (other.dip - self.dip) * k;
    }
}

/// Magnetic disturbance rejection: each sample's norm and dip (from the estimated vertical)
/// against a reference learned from the accepted samples; a different field that stays
/// consistent for `mag_accept_time` replaces the reference.
#[derive(Clone, Copy, Debug, Default)]
pub struct MagMonitor {
    reference: Option<Field>,
    /// A differing field: its running mean, the turning time it has been seen for (s), and
    /// its sample count.
    candidate: Option<(Field, Real, u32)>,
    /// Since when the field has agreed with the reference, s.
    undisturbed_since: Real,
    last_t: Option<Real>,
    /// The low-passed NED field (`mag_lp_tau`), uT.
    lp: Option<Vector3<Real>>,
}

/// What the monitor decided about one magnetometer sample.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum MagVerdict {
    /// Agrees with the reference.
    Accepted,
    /// Disagrees: not to be used.
    Disturbed,
    /// A new field has been consistent long enough and is now the reference.
    NewField,
}

impl MagVerdict {
    /// The status flags ([`crate::flags`]) this verdict sets, and whether the sample
    /// must be left out.
    pub fn flags(self) -> (u32, bool) {
        use crate::flags::{MAG_DISTURBED, MAG_NEW_FIELD};
        match self {
            MagVerdict::Accepted => (0, false),
            MagVerdict::Disturbed => (MAG_DISTURBED, true),
            MagVerdict::NewField => (MAG_NEW_FIELD, false),
        }
    }
}

impl MagMonitor {
    /// Sets the reference to the field of norm `norm` and dip `dip` (rad), known from elsewhere
    /// (the field a learned hard-iron correction leaves), in place of the one learned so far.
    pub fn set_reference(&mut self, norm: Real, dip: Real) {
        if self.reference.is_none() {
            self.undisturbed_since = Real::NEG_INFINITY;
        }
        self.reference = Some(Field { norm, dip });
        self.candidate = None;
    }

    /// Judges a sample at `t` with field vector `m_n` in the estimated NED frame, taken while
    /// the sensor turns at `turn_rate` (rad/s).
    pub fn check(&mut self, s: &DisturbanceSettings, t: Real, m_n: &Vector3<Real>, turn_rate: Real) -> MagVerdict {
        let dt = self.last_t.map_or(0.0, |l| (t - l).max(0.0));
        self.last_t = Some(t);
        let m_n = &if s.mag_lp_tau > 0.0 && m_n.iter().all(|v| v.is_finite()) {
            let lp = self.lp.get_or_insert(*m_n);
            *lp += (m_n - *lp) * lowpass_weight(dt, s.mag_lp_tau);
            *lp
        } else {
            *m_n
        };
        let norm = m_n.norm();
        // A zero (or non-finite) field has no direction to judge.
        if norm.is_nan() || norm <= 0.0 {
            return MagVerdict::Disturbed;
        }
        let f = Field { norm, dip: crate::math::fmath::atan2(m_n[2], sqrt(m_n[0] * m_n[0] + m_n[1] * m_n[1])) };
        let Some(reference) = self.reference.as_mut() else {
            // The first field is taken as undisturbed.
            self.reference = Some(f);
            self.undisturbed_since = Real::NEG_INFINITY;
            return MagVerdict::Accepted;
        };
        if !s.mag_rejection {
            return MagVerdict::Accepted;
        }
        if reference.matches(s, &f) {
            reference.follow(&f, lowpass_weight(dt, s.mag_ref_tau));
            self.candidate = None;
            return if t - self.undisturbed_since >= s.mag_undisturbed_time { MagVerdict::Accepted } else { MagVerdict::Disturbed };
        }
        self.undisturbed_since = t;
        match self.candidate.as_mut() {
            Some((c, turning, n)) if c.matches(s, &f) => {
                *n += 1;
                c.follow(&f, 1.0 / (*n as Real));
                if turn_rate >= s.mag_new_min_gyro {
                    *turning += dt;
                }
                if *turning >= s.mag_accept_time {
                    self.reference = Some(*c);
                    self.candidate = None;
                    self.undisturbed_since = Real::NEG_INFINITY;
                    return MagVerdict::NewField;
                }
            }
            _ => self.candidate = Some((f, 0.0, 1)),
        }
        MagVerdict::Disturbed
    }

    /// The reference dip angle (rad), once learned.
    pub fn reference_dip(&self) -> Option<Real> {
        self.reference.map(|r| r.dip)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rest_is_detected_at_the_same_time_at_every_rate() {
        // A still sensor whose accelerometer noise density (0.01 m/s^2·√s) puts a 1 kHz
        // sample's deviation (0.32 m/s^2 per axis) beyond `rest_accel` about every other
        // sample, and a 100 Hz sample's (0.1) within it.
        use rand::{Rng, SeedableRng};
        let s = DisturbanceSettings::default();
        let density = 0.01;
        for hz in [100.0, 1000.0] {
            let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(5);
            let mut normal = || {
                let (u1, u2): (Real, Real) = (rng.gen_range(Real::EPSILON..1.0), rng.gen());
                (-2.0 * u1.ln()).sqrt() * (2.0 * crate::math::real::consts::PI * u2).cos()
            };
            let (dt, mut r, mut first): (Real, _, Option<Real>) = (1.0 / hz, RestDetector::default(), None);
            let sd = density / dt.sqrt();
            for k in 0..(4.0 * hz) as usize {
                let f = Vector3::new(normal() * sd, normal() * sd, -9.81 + normal() * sd);
                let t = k as Real * dt;
                if r.update(&s, t, dt, &Vector3::zeros(), &f).is_some() && first.is_none() {
                    first = Some(t);
                }
            }
            let first = first.unwrap_or_else(|| panic!("{hz} Hz: no rest"));
            assert!((first - s.rest_time).abs() < 0.3, "{hz} Hz: rest from {first} s");
        }
    }

    #[test]
    fn rest_is_detected_after_the_minimum_time_only() {
        let s = DisturbanceSettings::default();
        let mut r = RestDetector::default();
        let bias = Vector3::new(0.004, -0.002, 0.001);
        let f = Vector3::new(0.0, 0.0, -9.81);
        let dt = 0.01;
        let mut first = None;
        for k in 0..400 {
            let t = k as Real * dt;
            if r.update(&s, t, dt, &bias, &f).is_some() && first.is_none() {
                first = Some(t);
            }
        }
        let first = first.expect("rest detected");
        assert!((first - s.rest_time).abs() <= dt + 1e-12, "detected at {first}");
        // Any rotation above the threshold ends it at once.
        assert!(r.update(&s, 4.0, dt, &Vector3::new(0.0, 0.0, 5.0), &f).is_none());
    }

    #[test]
    fn accel_rejection_recovers_after_the_timeout() {
        let s = DisturbanceSettings { accel_recover_time: 2.0, ..Default::default() };
        let mut a = AccelRejection::default();
        assert!(a.accept(&s, 0.0, 0.1, 1.0));
        assert!(!a.accept(&s, 1.0, 3.0, 1.0));
        assert!(!a.accept(&s, 2.9, 3.0, 1.0));
        assert!(a.accept(&s, 3.0, 3.0, 1.0));
        assert!(a.accept(&s, 3.1, 0.1, 1.0));
        assert!(!a.accept(&s, 3.2, 3.0, 1.0));
    }

    #[test]
    fn magnetic_disturbance_is_rejected_and_a_stable_new_field_accepted() {
        let s = DisturbanceSettings { mag_accept_time: 5.0, ..Default::default() };
        let mut m = MagMonitor::default();
        let dip: Real = 1.1;
        let earth = Vector3::new(dip.cos(), 0.0, dip.sin()) * 50.0;
        for k in 0..100 {
            assert_eq!(m.check(&s, k as Real * 0.1, &earth, 0.0), MagVerdict::Accepted);
        }
        // 20 % stronger: rejected; the dip alone off by 0.2 rad: rejected.
        assert_eq!(m.check(&s, 10.0, &(earth * 1.2), 0.0), MagVerdict::Disturbed);
        let tilted = Vector3::new((dip - 0.2).cos(), 0.0, (dip - 0.2).sin()) * 50.0;
        assert_eq!(m.check(&s, 10.1, &tilted, 0.0), MagVerdict::Disturbed);
        // A horizontal rotation of the field is invisible to norm and dip: it agrees, but is
        // used only once it has agreed for `mag_undisturbed_time` after the disturbance.
        let turned = Vector3::new(0.0, dip.cos(), dip.sin()) * 50.0;
        assert_eq!(m.check(&s, 10.2, &turned, 0.0), MagVerdict::Disturbed);
        assert_eq!(m.check(&s, 10.5, &turned, 0.0), MagVerdict::Disturbed);
        assert_eq!(m.check(&s, 10.65, &turned, 0.0), MagVerdict::Accepted);
        // A persistent new field is accepted after 5 s of turning, not before; time at rest
        // does not count.
        let magnet = earth * 1.5;
        let mut verdicts = vec![];
        for k in 0..100 {
            let t = 11.0 + k as Real * 0.1;
            let rate = if t < 13.0 { 0.0 } else { 1.0 };
            verdicts.push((t, m.check(&s, t, &magnet, rate)));
        }
        let (t_new, _) = verdicts.iter().find(|(_, v)| *v == MagVerdict::NewField).copied().expect("accepted");
        assert!((t_new - 18.0).abs() < 0.11, "new field accepted at {t_new}");
        assert!(verdicts.iter().filter(|(t, _)| *t < 17.95).all(|(_, v)| *v == MagVerdict::Disturbed));
        assert_eq!(m.check(&s, 21.0, &magnet, 1.0), MagVerdict::Accepted);
        assert_eq!(m.check(&s, 21.1, &earth, 1.0), MagVerdict::Disturbed);
    }

    #[test]
    fn low_pass_averages_noise_and_delays_a_step() {
        let s = DisturbanceSettings { mag_norm_tol: 0.01, mag_dip_tol: 0.01, mag_lp_tau: 0.5, ..Default::default() };
        let raw = DisturbanceSettings { mag_lp_tau: 0.0, ..s };
        let (mut m, mut m_raw) = (MagMonitor::default(), MagMonitor::default());
        let earth = Vector3::new(20.0, 0.0, 40.0);
        // Alternating +-1.5 % norm errors: each sample alone fails the 1 % test; the average passes.
        let mut raw_rejected = 0;
        for k in 0..200 {
            let x = earth * if k == 0 { 1.0 } else if k % 2 == 0 { 1.015 } else { 0.985 };
            let t = k as Real * 0.01;
            assert_ne!(m.check(&s, t, &x, 0.0), MagVerdict::Disturbed, "sample {k}");
            raw_rejected += usize::from(m_raw.check(&raw, t, &x, 0.0) == MagVerdict::Disturbed);
        }
        assert!(raw_rejected > 150, "raw rejected {raw_rejected}");
        // A 5 % step shows after ln(5 / 4) tau ~ 0.11 s of the average (1 % of 5 %).
        let mut first = None;
        for k in 0..100 {
            let t = 2.0 + k as Real * 0.01;
            if m.check(&s, t, &(earth * 1.05), 0.0) == MagVerdict::Disturbed && first.is_none() {
                first = Some(t - 2.0);
            }
        }
        let first = first.expect("step detected");
        assert!((0.08..0.16).contains(&first), "detected after {first} s");
    }
}
