//! The Model Predictive Observer's gain design: Kautz functions, the dual predictive-control
//! problem and the generic observer over a linearised model.

pub mod kautz;
pub mod mpc;
pub mod design;
