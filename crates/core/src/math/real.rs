//! The scalar type of the filters and of everything they compute with: `f64`, or `f32` with the
//! feature `f32` (firmware on a processor with a single-precision floating-point unit only).
//! The constants that depend on the precision (convergence tolerances of iterations, guards
//! near the resolution) are here, one value per type.

#[cfg(not(feature = "f32"))]
pub type Real = f64;
#[cfg(feature = "f32")]
pub type Real = f32;

/// The mathematical constants (`PI`, `TAU`, ...) in [`Real`].
#[cfg(not(feature = "f32"))]
pub use core::f64::consts;
#[cfg(feature = "f32")]
pub use core::f32::consts;

/// Whether [`Real`] is `f32`.
pub const SINGLE: bool = cfg!(feature = "f32");

// The Python bindings exchange f64 arrays with the core: a build that unifies the feature `f32`
// into them (features are additive) is refused here rather than by a cascade of type errors.
#[cfg(all(feature = "f32", feature = "bindings-f64"))]
compile_error!("the Python bindings need the core in f64: build the single-precision C library on its own, `cargo build -p mpo-ahrs-ffi --profile firmware --features f32`, not together with mpo-ahrs-py");

// Single precision covers what firmware runs: the per-sample filters and the harmonic
// calibration. The ellipsoid calibration and the MPOs' gain design (iterative dense linear
// algebra tuned to f64's resolution) stay in double precision.
#[cfg(all(feature = "f32", feature = "alloc"))]
compile_error!("the feature `f32` builds without `alloc`, `design` and `std` (the ellipsoid calibration and the MPOs' gain design are f64 only): `--no-default-features --features f32`");

/// A constant with one value per precision (literals that do not fit `f32` must not be seen by
/// an `f32` build).
macro_rules! per_precision {
    ($($(#[$doc:meta])* $name:ident = $f64:literal, $f32:literal;)*) => {$(
        $(#[$doc])*
        #[cfg(not(feature = "f32"))]
        pub const $name: Real = $f64;
        $(#[$doc])*
        #[cfg(feature = "f32")]
        pub const $name: Real = $f32;
    )*};
}

per_precision! {
    /// Relative size below which a number is noise beside another: an off-diagonal element
    /// of the one-sided Jacobi iteration, which has then converged (a few units in the last place).
    JACOBI_TOL = 1e-15, 1e-6;
    /// Relative size of a triangular factor's pivot below which a least-squares problem counts
    /// as rank deficient (far above the rounding of the factorisation).
    RANK_TOL = 1e-13, 1e-5;
    /// Relative norm below which a regression column counts as zero.
    ZERO_COLUMN = 1e-12, 1e-5;
    /// A positive number below which a norm counts as zero when dividing by it (well above the
    /// subnormal range).
    TINY = 1e-300, 1e-30;
    /// Largest variance of an Euler angle, rad²: an overflow guard, not a statement about the
    /// angle (anything beyond π² means "unknown"), leaving room for one step's growth.
    MAX_ANGLE_VAR = 1e100, 1e15;
}
