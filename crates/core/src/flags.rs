//! Status bits of an output row ([`crate::driver::Output::flags`]): what the estimator did since
//! the previous row. One set for every estimator; a bit an estimator never sets stays clear.

/// The accelerometer's tilt (the error-state filters: the gravity direction) corrected the attitude.
pub const ACCEL_USED: u32 = 1 << 0;
/// The accelerometer was set aside: its norm departed from g by more than `accel_reject` (free
/// fall, shocks, hard manoeuvres), or the error-state filters are still within `accel_recover_time`
/// of such a departure.
pub const ACCEL_REJECTED: u32 = 1 << 1;
/// The accelerometer's tilt innovation failed the chi-square gate (`gate_sigma`) and was not used.
pub const ACCEL_GATED: u32 = 1 << 2;
/// The magnetic heading corrected the heading.
pub const MAG_USED: u32 = 1 << 3;
/// The magnetic heading failed the innovation gate and was not used.
pub const MAG_GATED: u32 = 1 << 4;
/// The GPS course corrected the heading (above `gps_min_speed`, where the course is a heading).
pub const COURSE_USED: u32 = 1 << 5;
/// The GPS course failed the innovation gate and was not used.
pub const COURSE_GATED: u32 = 1 << 6;
/// Euler-angle filters: pitch was next to ±90°, where the Jacobians of the Euler kinematics were
/// bounded.
pub const PITCH_SATURATED: u32 = 1 << 7;
/// No heading source (magnetometer, GPS course, or an aircraft's track) has been seen since the
/// start: the yaw is relative, the gyro's integral from an arbitrary start, not a heading. On
/// every row where the heading is unobservable: a multicopter or hand-held device without
/// magnetometer, a vehicle whose GPS course is not its heading.
pub const HEADING_UNINITIALISED: u32 = 1 << 8;
/// The kinematic acceleration known from GPS (turn rate × velocity, along-track acceleration) was
/// removed from the accelerometer before levelling.
pub const ACCEL_COMPENSATED: u32 = 1 << 9;
/// MPO and ESMPO: a gain computation failed and the previous gain stayed in force.
pub const GAIN_FAILED: u32 = 1 << 10;
/// The filter has not started: it waits for an accelerometer sample close enough to g to level on.
pub const NOT_INITIALISED: u32 = 1 << 11;
/// The GPS acceleration (velocity change over the fix interval against the mean specific force)
/// corrected the attitude.
pub const GPS_ACCEL_USED: u32 = 1 << 12;
/// The GPS acceleration failed the innovation gate and was not used.
pub const GPS_ACCEL_GATED: u32 = 1 << 13;
/// Rest detected (error-state filters): the gyro reading measured the bias.
pub const REST: u32 = 1 << 14;
/// The magnetometer disagreed with the learned field (norm or dip), or had (next to) no
/// horizontal part ([`crate::model::measurement::MIN_HORIZONTAL_FIELD`]), and was not used (the
/// error-state filters' field monitor, and the Euler filters' field gate `mag_gate`).
pub const MAG_DISTURBED: u32 = 1 << 15;
/// A new magnetic field was accepted as the reference.
pub const MAG_NEW_FIELD: u32 = 1 << 16;
/// The IMU interval before this sample exceeded `max_imu_gap`: the motion during the outage
/// is unknown, so the attitude restarted from this sample (levelled tilt, heading from the
/// next magnetometer or course sample), keeping the gyro bias.
pub const IMU_GAP: u32 = 1 << 17;
/// The magnetometer was not used for heading: it disagreed with the GPS course (where the course
/// is a heading) by more than `mag_course_max_rms`, or, on a vehicle that waits for the hard iron
/// it learns from its turns (`mag_wait_for_hard_iron`, an aircraft), that hard iron is not learned
/// yet. The heading comes from the GPS and the gyro.
pub const MAG_INCONSISTENT: u32 = 1 << 18;
/// A GPS fix was a glitch (its velocity change disagreed with the accelerometer by more than
/// `gps_max_accel_mismatch`; for a position-only receiver, a position step no vehicle can make)
/// and was not used.
pub const GPS_REJECTED: u32 = 1 << 19;
