//! Scalar maths in [`Real`]: the platform's libm with `std` (faster) and the `libm` crate without
//! (its single- or double-precision function by the type), plus the
//! sine and cosine of small angles by their series (faster than libm on the per-sample path,
//! where the angles are a sample's rotation or correction).

use crate::math::real::Real;

macro_rules! unary {
    ($($name:ident),*) => {$(
        #[inline(always)]
        pub fn $name(x: Real) -> Real {
            #[cfg(feature = "std")]
            { x.$name() }
            #[cfg(not(feature = "std"))]
            { libm::Libm::<Real>::$name(x) }
        }
    )*};
}

unary!(sin, cos, sqrt, floor, ceil, exp, log2, asin);

/// `sqrt(x² + y²)` without overflow or underflow on the way.
#[inline(always)]
pub fn hypot(x: Real, y: Real) -> Real {
    #[cfg(feature = "std")]
    {
        x.hypot(y)
    }
    #[cfg(not(feature = "std"))]
    {
        libm::Libm::<Real>::hypot(x, y)
    }
}

/// Natural logarithm.
#[inline(always)]
pub fn ln(x: Real) -> Real {
    #[cfg(feature = "std")]
    {
        x.ln()
    }
    #[cfg(not(feature = "std"))]
    {
        libm::Libm::<Real>::log(x)
    }
}

/// `x` to the integer power `n`.
#[inline(always)]
pub fn powi(x: Real, n: i32) -> Real {
    #[cfg(feature = "std")]
    {
        x.powi(n)
    }
    #[cfg(not(feature = "std"))]
    {
        libm::Libm::<Real>::pow(x, n as Real)
    }
}

#[inline(always)]
pub fn atan2(y: Real, x: Real) -> Real {
    #[cfg(feature = "std")]
    {
        y.atan2(x)
    }
    #[cfg(not(feature = "std"))]
    {
        libm::Libm::<Real>::atan2(y, x)
    }
}

/// Largest `|x|` (rad) for which [`sin_cos`] uses its series.
pub const SMALL_ANGLE: Real = 0.0625;

/// Below this `|x|` the series of [`sin_cos`] and [`sinc_small`] are cut two terms earlier
/// (the first omitted terms are below `5e-17` relative): the usual per-sample angles are this
/// small, and without FMA instructions every term adds to the latency.
pub const TINY_ANGLE: Real = 1.0 / 128.0;

/// `(sin x, cos x)`: Taylor series for `|x| ≤` [`SMALL_ANGLE`] (to `x⁹` and `x⁸`; the first
/// omitted terms are below `3e-19` relative), libm beyond.
#[inline]
pub fn sin_cos(x: Real) -> (Real, Real) {
    if x.abs() <= TINY_ANGLE {
        let x2 = x * x;
        (x + x * x2 * (-1.0 / 6.0 + x2 * (1.0 / 120.0)), 1.0 + x2 * (-0.5 + x2 * (1.0 / 24.0 + x2 * (-1.0 / 720.0))))
    } else if x.abs() <= SMALL_ANGLE {
        let x2 = x * x;
        let s = x + x * x2 * (-1.0 / 6.0 + x2 * (1.0 / 120.0 + x2 * (-1.0 / 5040.0 + x2 * (1.0 / 362_880.0))));
        let c = 1.0 + x2 * (-0.5 + x2 * (1.0 / 24.0 + x2 * (-1.0 / 720.0 + x2 * (1.0 / 40_320.0))));
        (s, c)
    } else {
        (sin(x), cos(x))
    }
}

/// `sin(x)/x` for `|x| ≤` [`SMALL_ANGLE`], by the series of [`sin_cos`] (finite at 0).
#[inline]
pub fn sinc_small(x: Real) -> Real {
    let x2 = x * x;
    if x.abs() <= TINY_ANGLE {
        return 1.0 + x2 * (-1.0 / 6.0 + x2 * (1.0 / 120.0));
    }
    1.0 + x2 * (-1.0 / 6.0 + x2 * (1.0 / 120.0 + x2 * (-1.0 / 5040.0 + x2 * (1.0 / 362_880.0))))
}

#[inline(always)]
pub fn fabs(x: Real) -> Real {
    x.abs()
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    /// Distance in units in the last place.
    fn ulps(a: Real, b: Real) -> Real {
        (a - b).abs() / (Real::EPSILON * a.abs().max(b.abs()).max(Real::MIN_POSITIVE))
    }

    #[test]
    fn small_angle_sine_and_cosine_agree_with_libm() {
        let mut rng = ChaCha8Rng::seed_from_u64(8);
        for _ in 0..100_000 {
            let x = rng.gen_range(-SMALL_ANGLE..SMALL_ANGLE) * (10 as Real).powi(-rng.gen_range(0..8));
            let (s, c) = sin_cos(x);
            assert!(ulps(s, sin(x)) <= 1.0 && ulps(c, cos(x)) <= 1.0, "{x}");
            assert!(ulps(sinc_small(x) * x, sin(x)) <= 2.0 || x == 0.0);
        }
        assert_eq!(sin_cos(0.0), (0.0, 1.0));
        assert_eq!(sinc_small(0.0), 1.0);
        // Beyond the series: libm itself.
        assert_eq!(sin_cos(0.5), (sin(0.5), cos(0.5)));
    }
}
