//! Scalar and rotation maths: the `libm` scalar functions every module calls, rotations in
//! their three forms, and the kinematics that propagate them.

pub mod real;
pub mod fmath;
pub mod rotation;
pub mod kinematics;
