//! mpo-ahrs core: attitude and heading estimation without allocation or I/O in per-sample paths.
//!
//! Conventions (SYSTEM.md section 2): navigation frame NED, body frame FRD, Z-Y-X Euler angles
//! (yaw, pitch, roll), Hamilton quaternions scalar first, body-to-navigation; SI units.
#![cfg_attr(not(feature = "std"), no_std)]

mod fmath;
pub mod settings;
pub mod rotation;
pub mod kinematics;
pub mod measurement;
pub mod aiding;
pub mod euler_filter;
pub mod ekf;
pub mod mpo;
pub mod driver;
pub mod linalg;
pub mod kautz;
pub mod mpc;
pub mod magcal;
pub mod disturbance;
pub mod eskf;
#[cfg(feature = "std")]
pub mod model_mpo;
#[cfg(feature = "std")]
pub mod esmpo;
