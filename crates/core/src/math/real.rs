//! The scalar type of the filters and of everything they compute with.

pub type Real = f64;

/// The mathematical constants (`PI`, `TAU`, ...) in [`Real`].
pub use core::f64::consts;
