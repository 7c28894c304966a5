//! What makes a measurement usable: GPS aiding (levelling, course, GPS acceleration), the
//! detection of disturbances (rest, acceleration, magnetic field) and the innovation gates.

pub mod gps;
pub mod disturbance;
pub mod gate;
pub mod heading_sources;
