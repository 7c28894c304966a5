//! mpo-ahrs core: attitude and heading estimation without allocation or I/O in per-sample paths.
//!
//! Conventions (SYSTEM.md section 2): navigation frame NED, body frame FRD, Z-Y-X Euler angles
//! (yaw, pitch, roll), Hamilton quaternions scalar first, body-to-navigation; SI units.
//!
//! Layout: [`math`] (scalar functions, rotations, kinematics), [`model`] (measurements, noise),
//! [`aiding`] (GPS aiding, disturbance detection, gates), [`filter`] (the per-sample filters),
//! [`observer`] (the MPO's gain design), [`linalg`] (the design's dense linear algebra),
//! [`calib`] (magnetometer calibration), [`driver`] (running a filter over streams), [`flags`].
#![cfg_attr(not(feature = "std"), no_std)]

pub mod math;
pub mod ranges;
pub mod model;
pub mod aiding;
pub mod flags;
pub mod driver;
pub mod filter;
pub mod linalg;
pub mod observer;
pub mod calib;
