//! What the sensors measure: tilt, heading and course as functions of the attitude, and the
//! noise model the filters weigh them with.

pub mod measurement;
pub mod noise;
