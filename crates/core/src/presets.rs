//! Vehicle presets: the settings that follow from what the vehicle is, the same for every face
//! of the library (Rust, C, Python, command line). Each kind documents how it moves
//! ([`Behaviour`]); the settings follow from that:
//!
//! * a car's GPS course is its heading and its body velocity is forward (no side slip), so the
//!   course gives the heading even without a magnetometer;
//! * a fixed-wing aircraft's course is its track (it crabs in wind), so the course is not a
//!   heading and the body velocity is the GPS velocity; without a magnetometer the track starts
//!   the heading within the crab angle, and the GPS acceleration of its turns refines it; its
//!   turns and turbulence defeat per-sample accelerometer levelling, so while GPS is fresh the
//!   tilt comes from the GPS acceleration alone;
//! * a multicopter hovers, turns on the spot and flies in any direction: its track says nothing
//!   of its heading, which only a magnetometer observes; it starts and stops within a GPS
//!   interval in any direction, which per-sample compensation follows no better than an
//!   aircraft's turns, so while GPS is fresh its tilt too comes from the GPS acceleration;
//! * a hand-held device points anywhere and has no GPS to speak of: the error-state filters'
//!   settings chosen by cross-validation on hand-held recordings;
//! * of an unknown vehicle nothing is assumed about its motion: the course is not taken for a
//!   heading; the error-state filters' settings are the hand-held ones, the only ones chosen on
//!   data no tuning saw.
//!
//! The MPO's process-weight multiplier `q_scale` per vehicle was tuned on simulation seeds 0-99:
//! a car's per-sample levelling prefers a smoother gain, an aircraft's 1 Hz GPS tilt a quicker
//! one. A multicopter keeps the MPOs' defaults: a quicker gain levels it better but follows the
//! errors of an uncalibrated magnetometer in yaw more closely, and the total error grows
//! (simulated multicopter, seeds 0-3, RMS roll/pitch/yaw: MPO 0.71/0.66/6.1° at `q_scale` 10,
//! 0.41/0.34/8.2° at 100; ESMPO 1.25/1.05/8.8° at 1, 0.86/0.79/12.1° at 30). With a harmonic (heading-only) magnetometer calibration the aircraft MPO weighs the
//! heading less ([`Vehicle::mpo_harmonic_heading_noise`]): five terms cannot represent the
//! vertical hard iron that banked turns expose, and the quick gain that follows the GPS tilt
//! would follow that residual just as quickly.

use crate::math::real::Real;
use crate::aiding::gps::{AidingSettings, BodyVelocity};
use crate::filter::error_state::EsSettings;
use crate::filter::euler::FilterSettings;

/// The kind of vehicle a preset is for.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Vehicle {
    Car,
    Aircraft,
    Multicopter,
    Handheld,
    Unknown,
}

/// How a kind of vehicle moves: what the presets assume of it.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Behaviour {
    /// The GPS course over ground is the vehicle's heading (it goes where it points).
    pub course_is_heading: bool,
    /// Its velocity may have a sideways part in the body: crab in wind, side slip, flying sideways.
    pub side_slip: bool,
    /// It may hover or stand still in the air, where the GPS course means nothing.
    pub hovers: bool,
    /// It may turn on the spot, changing heading without moving.
    pub turns_on_spot: bool,
    /// It may point up or down, beyond the Euler-angle filters' pitch domain.
    pub points_up: bool,
    /// Without a magnetometer, the heading still comes from GPS: the course (a car), or the track
    /// within the crab angle refined by the GPS acceleration in turns (an aircraft). Where false,
    /// a log without a magnetometer leaves the yaw relative (`HEADING_UNINITIALISED`).
    pub heading_without_mag: bool,
    /// Its magnetometer's hard iron is learned from its turns, without a heading reference
    /// ([`crate::calib::hard_iron`]): a magnetometer mounted in a vehicle (an airframe, a
    /// multicopter's frame and motors) whose course is not its heading, so that the course-based
    /// calibration has nothing to learn against. Not a car (its course calibrates it), nor a
    /// hand-held device, whose magnetometer the device calibrates itself and whose field indoors
    /// changes with the place, not with its turns.
    pub learns_hard_iron: bool,
    /// The estimator recommended for it.
    pub recommended: &'static str,
}

/// The ESKF's `hard_iron_error_tau` (s) on a vehicle that learns its hard iron in flight: what
/// the learned correction leaves (a switched electrical load, soft iron, anomalies near the
/// ground) is weighted as an error correlated over this time, so that the GPS acceleration of
/// the turns keeps the heading where the field is off. Simulated flight with the road
/// impairments, seeds 0-4, yaw mean abs error after 120 s: ESKF 3.6° at 0 (the full weight),
/// 2.6° at 30 s, 2.7° at 300 s. The Euler filters and the ESMPO keep the full weight, their
/// heading without a magnetometer being the weaker one (MPO 6.2° at 0, 13° at 30 s; ESMPO 5.1°
/// and 5.9°).
pub const ESKF_HARD_IRON_ERROR_TAU: Real = 30.0;

/// ESKF and ESMPO settings of hand-held motion (and of an unknown vehicle), chosen by
/// leave-one-trial-out cross-validation on 22 hand-held recordings at 286 Hz: each fold chose
/// them on the other 21 recordings. Each is a density or a time constant, the same at any rate.
pub mod handheld {
    use crate::math::real::Real;
    /// Tilt-noise inflation scale under acceleration, m/s²: hand-held motion keeps the specific
    /// force within a few m/s² of g for long stretches, whose low-passed direction is still a
    /// good tilt measurement; the core's 0.5 m/s² discards most of it.
    pub const ACCEL_SOFT: Real = 4.0;
    /// Gyro noise, rad/s/√Hz: a MEMS gyro held still, below the core's vehicle-grade 0.005.
    pub const GYRO_NOISE: Real = 0.002;
    /// Rest threshold of the low-passed gyro norm, rad/s: a hand held still trembles below it,
    /// where the core's 0.05 rad/s also takes slow turns for rest.
    pub const REST_GYRO: Real = 0.02;
    /// Two stages in the low-pass of the specific force: the accelerations of hand-held motion,
    /// a second or so each, averaged out five times better than by one stage at the same lag.
    pub const ACCEL_LP_ORDER: u32 = 2;
    /// Tilt noise, rad·√s: with `GYRO_NOISE` the accelerometer's correction follows the
    /// low-passed direction with a time constant of about 1.5 s (`TILT_NOISE / GYRO_NOISE`), on
    /// top of the low-pass's 3 s: a hand turns fast enough that the gyro's errors outgrow the
    /// core's 4 s.
    pub const TILT_NOISE: Real = 0.003;
    /// Gyro-bias random walk, rad/s/√s: a handled MEMS gyro warms and its bias moves by about
    /// 0.06°/s in 100 s, ten times the core's vehicle-grade 1e-5.
    pub const BIAS_WALK: Real = 1e-4;
    /// Noise density of the bias measured at rest, rad/s·√s: a still hand is not a still
    /// table. With `BIAS_WALK` the bias at rest is known to about 0.06°/s (`√(BIAS_WALK ·
    /// REST_BIAS_NOISE)`), not the core's 0.006°/s, so a slow turn below `REST_GYRO` taken for
    /// rest cannot pin it to the turn rate.
    pub const REST_BIAS_NOISE: Real = 0.01;
}

impl Vehicle {
    /// Every preset, by name.
    pub const ALL: [(&'static str, Vehicle); 5] = [
        ("car", Vehicle::Car),
        ("aircraft", Vehicle::Aircraft),
        ("multicopter", Vehicle::Multicopter),
        ("handheld", Vehicle::Handheld),
        ("unknown", Vehicle::Unknown),
    ];

    /// Other names of presets: `"flight"` (the logs' and simulator's name of an aircraft run),
    /// `"fixed-wing"`, `"hand-held"`.
    pub const ALIASES: [(&'static str, Vehicle); 3] =
        [("flight", Vehicle::Aircraft), ("fixed-wing", Vehicle::Aircraft), ("hand-held", Vehicle::Handheld)];

    /// The preset of a name of [`ALL`](Self::ALL) or [`ALIASES`](Self::ALIASES).
    pub fn from_name(name: &str) -> Option<Self> {
        Self::ALL.iter().chain(Self::ALIASES.iter()).find(|(n, _)| *n == name).map(|&(_, v)| v)
    }

    /// The preset's name in [`ALL`](Self::ALL).
    pub fn name(self) -> &'static str {
        Self::ALL.iter().find(|(_, v)| *v == self).map_or("unknown", |(n, _)| n)
    }

    /// How this kind of vehicle moves.
    pub fn behaviour(self) -> Behaviour {
        let b = Behaviour {
            course_is_heading: false,
            side_slip: true,
            hovers: false,
            turns_on_spot: false,
            points_up: false,
            heading_without_mag: false,
            learns_hard_iron: false,
            recommended: "eskf",
        };
        match self {
            Vehicle::Car => Behaviour { course_is_heading: true, side_slip: false, heading_without_mag: true, recommended: "ekf", ..b },
            Vehicle::Aircraft => Behaviour { heading_without_mag: true, learns_hard_iron: true, recommended: "ekf", ..b },
            Vehicle::Multicopter => Behaviour { hovers: true, turns_on_spot: true, learns_hard_iron: true, ..b },
            Vehicle::Handheld | Vehicle::Unknown => Behaviour { hovers: true, turns_on_spot: true, points_up: true, ..b },
        }
    }

    /// Whether the GPS course over ground is the vehicle's heading.
    pub fn course_is_heading(self) -> bool {
        self.behaviour().course_is_heading
    }

    /// The aiding settings of this vehicle on top of `base` (only the vehicle-dependent entries
    /// change).
    pub fn aiding(self, base: AidingSettings) -> AidingSettings {
        let b = self.behaviour();
        let mut sources = base.heading_sources;
        sources.online_hard_iron = b.learns_hard_iron;
        // Where GPS gives a heading meanwhile, an unknown hard iron (up to twice the horizontal
        // field) would only pull it away.
        sources.mag_wait_for_hard_iron = b.learns_hard_iron && b.heading_without_mag;
        AidingSettings {
            heading_sources: sources,
            gps_course_is_heading: b.course_is_heading,
            body_velocity: if b.side_slip { BodyVelocity::FromGps } else { BodyVelocity::Forward },
            accel_when_gps: !matches!(self, Vehicle::Aircraft | Vehicle::Multicopter),
            track_starts_heading: b.heading_without_mag && !b.course_is_heading,
            ..base
        }
    }

    /// The Euler-angle filters' settings (EKF; the MPO's `filter`) of this vehicle on top of `base`.
    pub fn filter(self, base: FilterSettings) -> FilterSettings {
        let mut aiding = self.aiding(base.aiding);
        // The hard iron is learned by the error-state filters only: the Euler filters hold tilt
        // poorly in flight while their magnetometer waits, and a position-only flight (seed 3)
        // went from 0.48 / 0.62 / 6.1 deg (EKF) and 0.57 / 0.50 / 6.9 deg (MPO) to 0.80 / 1.05 /
        // 8.5 and 1.9 / 1.9 / 32 deg with it.
        aiding.heading_sources.online_hard_iron = false;
        aiding.heading_sources.mag_wait_for_hard_iron = false;
        FilterSettings { aiding, ..base }
    }

    /// The error-state filters' settings (ESKF; the ESMPO's `filter`) of this vehicle on top of
    /// `base`.
    pub fn error_state(self, base: EsSettings) -> EsSettings {
        let mut s = EsSettings { aiding: self.aiding(base.aiding), ..base };
        if self.behaviour().learns_hard_iron {
            s.aiding.heading_sources.hard_iron_error_tau = ESKF_HARD_IRON_ERROR_TAU;
        }
        if matches!(self, Vehicle::Handheld | Vehicle::Unknown) {
            s.aiding.accel_soft = handheld::ACCEL_SOFT;
            s.noise.gyro_noise = handheld::GYRO_NOISE;
            s.disturbance.rest_gyro = handheld::REST_GYRO;
            s.accel_lp_order = handheld::ACCEL_LP_ORDER;
            s.noise.tilt_noise = handheld::TILT_NOISE;
            s.noise.bias_walk = handheld::BIAS_WALK;
            s.disturbance.rest_bias_noise = handheld::REST_BIAS_NOISE;
        }
        s
    }

    /// The MPO's `q_scale` for this vehicle (None: the MPO's default).
    pub fn mpo_q_scale(self) -> Option<Real> {
        match self {
            Vehicle::Car => Some(3.0),
            Vehicle::Aircraft => Some(100.0),
            _ => None,
        }
    }

    /// The MPO's heading weight (`heading_noise`, rad·√s) with a harmonic magnetometer
    /// calibration (None: the default weight, which a field calibration or an undistorted
    /// magnetometer keeps).
    pub fn mpo_harmonic_heading_noise(self) -> Option<Real> {
        // 5 rad per sample at 100 Hz.
        (self == Vehicle::Aircraft).then_some(0.5)
    }
}

#[cfg(feature = "design")]
mod design_presets {
    use super::Vehicle;
    use crate::filter::error_state::esmpo::EsmpoSettings;
    use crate::filter::euler::mpo::MpoSettings;

    impl Vehicle {
        /// The MPO's settings of this vehicle on top of `base`; `harmonic` when a harmonic
        /// magnetometer calibration corrects the heading.
        pub fn mpo(self, base: MpoSettings, harmonic: bool) -> MpoSettings {
            let mut s = MpoSettings { filter: self.filter(base.filter), ..base };
            s.q_scale = self.mpo_q_scale().unwrap_or(s.q_scale);
            if let Some(h) = self.mpo_harmonic_heading_noise().filter(|_| harmonic) {
                s.filter.noise.heading_noise = h;
            }
            s
        }

        /// The ESMPO's settings of this vehicle on top of `base`: the error-state settings,
        /// except that it keeps the learned hard iron's magnetometer at its full weight (see
        /// [`ESKF_HARD_IRON_ERROR_TAU`](super::ESKF_HARD_IRON_ERROR_TAU)).
        pub fn esmpo(self, base: EsmpoSettings) -> EsmpoSettings {
            let mut s = EsmpoSettings { filter: self.error_state(base.filter), ..base };
            s.filter.aiding.heading_sources.hard_iron_error_tau = base.filter.aiding.heading_sources.hard_iron_error_tau;
            s
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_and_vehicle_rules() {
        assert_eq!(Vehicle::from_name("flight"), Some(Vehicle::Aircraft));
        assert_eq!(Vehicle::from_name("hand-held"), Some(Vehicle::Handheld));
        assert_eq!(Vehicle::from_name("boat"), None);
        for (name, v) in Vehicle::ALL {
            assert_eq!((Vehicle::from_name(name), v.name()), (Some(v), name));
        }
        let car = Vehicle::Car.aiding(AidingSettings::default());
        assert!(car.gps_course_is_heading && car.accel_when_gps && car.body_velocity == BodyVelocity::Forward);
        assert!(!car.track_starts_heading);
        let air = Vehicle::Aircraft.aiding(AidingSettings::default());
        assert!(!air.gps_course_is_heading && !air.accel_when_gps && air.body_velocity == BodyVelocity::FromGps);
        assert!(air.track_starts_heading);
        let copter = Vehicle::Multicopter.aiding(AidingSettings::default());
        assert!(!copter.gps_course_is_heading && !copter.accel_when_gps && !copter.track_starts_heading);
        for v in [Vehicle::Handheld, Vehicle::Unknown] {
            let a = v.aiding(AidingSettings::default());
            assert!(!a.gps_course_is_heading && a.accel_when_gps && !a.track_starts_heading, "{v:?}");
        }
    }

    #[test]
    fn error_state_presets() {
        let base = EsSettings::default();
        let hand = Vehicle::Handheld.error_state(base);
        assert_eq!((hand.aiding.accel_soft, hand.noise.gyro_noise, hand.disturbance.rest_gyro), (4.0, 0.002, 0.02));
        assert_eq!((hand.accel_lp_order, hand.noise.tilt_noise, hand.noise.bias_walk, hand.disturbance.rest_bias_noise), (2, 0.003, 1e-4, 0.01));
        assert_eq!(Vehicle::Unknown.error_state(base), hand);
        let car = Vehicle::Car.error_state(base);
        assert_eq!((car.aiding.accel_soft, car.noise, car.disturbance, car.accel_lp_order), (base.aiding.accel_soft, base.noise, base.disturbance, base.accel_lp_order));
        assert!(hand.validate().is_ok() && car.validate().is_ok());
    }
}
