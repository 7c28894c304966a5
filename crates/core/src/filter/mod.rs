//! The per-sample attitude filters: the Euler-angle family (EKF and MPO, the paper's state) and
//! the error-state family (ESKF and ESMPO, all attitudes).

pub mod kalman;
pub mod lifecycle;
pub mod gps_update;
pub mod euler;
pub mod error_state;
