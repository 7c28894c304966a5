//! mpo-ahrs core: attitude and heading estimation without allocation or I/O in per-sample paths.
//!
//! Conventions (docs/theory.md): navigation frame NED, body frame FRD, Z-Y-X Euler angles
//! (yaw, pitch, roll), Hamilton quaternions scalar first, body-to-navigation; SI units.
//!
//! Layout: [`math`] (scalar functions, rotations, kinematics), [`model`] (measurements, noise),
//! [`aiding`] (GPS aiding, disturbance detection, gates), [`filter`] (the per-sample filters),
//! [`observer`] (the MPO's gain design), [`linalg`] (the design's dense linear algebra),
//! [`calib`] (magnetometer calibration), [`driver`] (running a filter over streams), [`flags`],
//! [`presets`] (vehicle settings).
//!
//! Features: without any, the per-sample filters (EKF, ESKF), the measurement models, the
//! harmonic calibration and the driver build with neither `std` nor an allocator; `alloc` adds
//! the ellipsoid calibration, `design` (implies `alloc`) the MPO's gain design and the two MPOs,
//! which design their gain online; `std` (default, with `design`) uses the platform's libm.
#![cfg_attr(not(feature = "std"), no_std)]

#[cfg(feature = "alloc")]
extern crate alloc;

pub mod math;
pub use math::real::Real;
pub mod ranges;
pub mod model;
pub mod aiding;
pub mod flags;
pub mod driver;
pub mod filter;
#[cfg(feature = "design")]
pub mod linalg;
#[cfg(feature = "design")]
pub mod observer;
pub mod calib;
pub mod presets;
