//! Status bits of an output row ([`crate::driver::Output::flags`]): what the estimator did since
//! the previous row. One set for every estimator; a bit an estimator never sets stays clear.

pub const ACCEL_USED: u32 = 1 << 0;
pub const ACCEL_REJECTED: u32 = 1 << 1;
pub const ACCEL_GATED: u32 = 1 << 2;
pub const MAG_USED: u32 = 1 << 3;
pub const MAG_GATED: u32 = 1 << 4;
pub const COURSE_USED: u32 = 1 << 5;
pub const COURSE_GATED: u32 = 1 << 6;
pub const PITCH_SATURATED: u32 = 1 << 7;
pub const HEADING_UNINITIALISED: u32 = 1 << 8;
pub const ACCEL_COMPENSATED: u32 = 1 << 9;
pub const GAIN_FAILED: u32 = 1 << 10;
pub const NOT_INITIALISED: u32 = 1 << 11;
pub const GPS_ACCEL_USED: u32 = 1 << 12;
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
