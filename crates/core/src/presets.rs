//! Vehicle presets: the settings that follow from what the vehicle is, the same for every face
//! of the library (Rust, Python, command line).
//!
//! * a car's GPS course is its heading and its body velocity is forward (no side slip);
//! * an aircraft's course is its track (wind), so the course is not a heading and the body
//!   velocity is the GPS velocity; its turns and turbulence defeat per-sample accelerometer
//!   levelling, so while GPS is fresh the tilt comes from the GPS acceleration alone;
//! * of an unknown vehicle nothing is assumed: the core's defaults but for the course, which is
//!   not taken for a heading.
//!
//! The MPO's process-weight multiplier `q_scale` per vehicle was tuned on simulation seeds 0-99:
//! a car's per-sample levelling prefers a smoother gain, an aircraft's 1 Hz GPS tilt a quicker
//! one. With a harmonic (heading-only) magnetometer calibration the aircraft MPO weighs the
//! heading less ([`Vehicle::mpo_harmonic_heading_noise`]): five terms cannot represent the
//! vertical hard iron that banked turns expose, and the quick gain that follows the GPS tilt
//! would follow that residual just as quickly.

use crate::aiding::gps::{AidingSettings, BodyVelocity};

/// The kind of vehicle a preset is for.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Vehicle {
    Car,
    Aircraft,
    Unknown,
}

impl Vehicle {
    /// Every preset, by name.
    pub const ALL: [(&'static str, Vehicle); 3] = [("car", Vehicle::Car), ("aircraft", Vehicle::Aircraft), ("unknown", Vehicle::Unknown)];

    /// The preset of a name of [`ALL`](Self::ALL); `"flight"` (the logs' and simulator's name of
    /// an aircraft run) is the aircraft.
    pub fn from_name(name: &str) -> Option<Self> {
        match name {
            "flight" => Some(Vehicle::Aircraft),
            _ => Self::ALL.iter().find(|(n, _)| *n == name).map(|&(_, v)| v),
        }
    }

    /// Whether the GPS course over ground is the vehicle's heading.
    pub fn course_is_heading(self) -> bool {
        self == Vehicle::Car
    }

    /// The aiding settings of this vehicle on top of `base` (only the vehicle-dependent entries
    /// change).
    pub fn aiding(self, base: AidingSettings) -> AidingSettings {
        AidingSettings {
            gps_course_is_heading: self.course_is_heading(),
            body_velocity: if self == Vehicle::Car { BodyVelocity::Forward } else { BodyVelocity::FromGps },
            accel_when_gps: self != Vehicle::Aircraft,
            ..base
        }
    }

    /// The MPO's `q_scale` for this vehicle (None: the MPO's default).
    pub fn mpo_q_scale(self) -> Option<f64> {
        match self {
            Vehicle::Car => Some(3.0),
            Vehicle::Aircraft => Some(100.0),
            Vehicle::Unknown => None,
        }
    }

    /// The MPO's heading weight (`heading_noise`, rad·√s) with a harmonic magnetometer
    /// calibration (None: the default weight, which a field calibration or an undistorted
    /// magnetometer keeps).
    pub fn mpo_harmonic_heading_noise(self) -> Option<f64> {
        // 5 rad per sample at 100 Hz.
        (self == Vehicle::Aircraft).then_some(0.5)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_and_vehicle_rules() {
        assert_eq!(Vehicle::from_name("flight"), Some(Vehicle::Aircraft));
        assert_eq!(Vehicle::from_name("boat"), None);
        for (name, v) in Vehicle::ALL {
            assert_eq!(Vehicle::from_name(name), Some(v));
        }
        let car = Vehicle::Car.aiding(AidingSettings::default());
        assert!(car.gps_course_is_heading && car.accel_when_gps && car.body_velocity == BodyVelocity::Forward);
        let air = Vehicle::Aircraft.aiding(AidingSettings::default());
        assert!(!air.gps_course_is_heading && !air.accel_when_gps && air.body_velocity == BodyVelocity::FromGps);
        let unknown = Vehicle::Unknown.aiding(AidingSettings::default());
        assert!(!unknown.gps_course_is_heading && unknown.accel_when_gps);
    }
}
