//! Scalar maths: the platform's libm with `std` (faster) and the `libm` crate without, plus the
//! few functions that the estimators evaluate on every sample, written out here because the
//! libm calls dominated a filter step: `atan2` (table plus series, within about 1 ulp of libm)
//! and the sine and cosine of small angles (Taylor series, libm beyond).

macro_rules! unary {
    ($($name:ident),*) => {$(
        #[inline(always)]
        pub fn $name(x: f64) -> f64 {
            #[cfg(feature = "std")]
            { x.$name() }
            #[cfg(not(feature = "std"))]
            { libm::$name(x) }
        }
    )*};
}

unary!(sin, cos, sqrt, floor);

#[inline(always)]
fn libm_atan2(y: f64, x: f64) -> f64 {
    #[cfg(feature = "std")]
    {
        y.atan2(x)
    }
    #[cfg(not(feature = "std"))]
    {
        libm::atan2(y, x)
    }
}

/// `atan(j/8)` for `j = 0..=8`, as the nearest double and the remainder.
const ATAN_EIGHTHS: [(f64, f64); 9] = [
    (0.0, 0.0),
    (0.12435499454676144, -3.1253241424539383e-18),
    (0.24497866312686414, 1.0698755618734451e-17),
    (0.35877067027057225, -2.4623815582638635e-17),
    (0.4636476090008061, 2.2698777452961687e-17),
    (0.5585993153435624, -5.4556305485916264e-18),
    (0.6435011087932844, 1.5834785051444286e-17),
    (0.7188299996216245, -2.1478388444456983e-17),
    (0.7853981633974483, 3.061616997868383e-17),
];
/// π/2 and π as the nearest double and the remainder.
const PI_2: (f64, f64) = (core::f64::consts::FRAC_PI_2, 6.123233995736766e-17);
const PI: (f64, f64) = (core::f64::consts::PI, 1.2246467991473532e-16);

/// `atan(r) − r` for `|r| ≤ 1/16`: the alternating series to `r¹³/13`; the first omitted term is
/// below `1e-18 |r|`.
#[inline(always)]
fn atan_small_tail(r: f64) -> f64 {
    let r2 = r * r;
    let p = -1.0 / 3.0 + r2 * (1.0 / 5.0 + r2 * (-1.0 / 7.0 + r2 * (1.0 / 9.0 + r2 * (-1.0 / 11.0 + r2 * (1.0 / 13.0)))));
    r * r2 * p
}

/// Four-quadrant arctangent of `y/x` (rad, in [−π, π]), as libm's: within about 1 ulp of it,
/// with libm's own results for zeros, infinities, NaN and subnormals. The ratio of the smaller
/// to the larger magnitude `z ∈ [0, 1]` is reduced to `r = (z − c)/(1 + z c)` with `c = j/8` the
/// nearest eighth (`|r| ≤ 1/16`), `atan z = atan c + atan r`, `atan r` by its series.
#[inline]
pub fn atan2(y: f64, x: f64) -> f64 {
    let (ax, ay) = (x.abs(), y.abs());
    if !(ax.is_normal() && ay.is_normal()) {
        return libm_atan2(y, x);
    }
    let swap = ay > ax;
    let z = if swap { ax / ay } else { ay / ax };
    // z ∈ (0, 1]: the nearest eighth, as an index 0..=8.
    let j = (z * 8.0 + 0.5) as usize;
    let c = j as f64 * 0.125;
    let r = (z - c) / (1.0 + z * c);
    let (hi, lo) = ATAN_EIGHTHS[j];
    let tail = lo + atan_small_tail(r);
    // atan z = hi + r + tail; then π/2 − that when swapped, π − that for x < 0.
    let mut v = if swap { (PI_2.0 - hi - r) + (PI_2.1 - tail) } else { hi + r + tail };
    if x < 0.0 {
        v = (PI.0 - v) + PI.1;
    }
    v.copysign(y)
}

/// Largest `|x|` (rad) for which [`sin_cos`] uses its series.
pub const SMALL_ANGLE: f64 = 0.0625;

/// `(sin x, cos x)`: Taylor series for `|x| ≤` [`SMALL_ANGLE`] (to `x⁹` and `x⁸`; the first
/// omitted terms are below `3e-19` relative), libm beyond.
#[inline]
pub fn sin_cos(x: f64) -> (f64, f64) {
    if x.abs() <= SMALL_ANGLE {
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
pub fn sinc_small(x: f64) -> f64 {
    let x2 = x * x;
    1.0 + x2 * (-1.0 / 6.0 + x2 * (1.0 / 120.0 + x2 * (-1.0 / 5040.0 + x2 * (1.0 / 362_880.0))))
}

#[inline(always)]
pub fn fabs(x: f64) -> f64 {
    x.abs()
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    /// Distance in units in the last place.
    fn ulps(a: f64, b: f64) -> f64 {
        (a - b).abs() / (f64::EPSILON * a.abs().max(b.abs()).max(f64::MIN_POSITIVE))
    }

    #[test]
    fn atan2_agrees_with_libm_within_an_ulp_or_two() {
        let mut rng = ChaCha8Rng::seed_from_u64(7);
        let mut worst: f64 = 0.0;
        for i in 0..1_000_000 {
            // Magnitudes over many decades, all four quadrants, near-equal magnitudes.
            let scale = 10f64.powi(rng.gen_range(-30..30));
            let (y, x) = match i % 4 {
                0 => (rng.gen_range(-1.0..1.0), rng.gen_range(-1.0..1.0)),
                1 => (rng.gen_range(-1.0..1.0) * scale, rng.gen_range(-1.0..1.0)),
                2 => {
                    let a: f64 = rng.gen_range(-1.0..1.0);
                    (a, a * (1.0 + rng.gen_range(-1e-9..1e-9)) * if rng.gen() { 1.0 } else { -1.0 })
                }
                _ => (rng.gen_range(-1.0..1.0) * 1e-3, -1.0 + rng.gen_range(-1e-3..1e-3)),
            };
            let u = ulps(atan2(y, x), libm_atan2(y, x));
            worst = worst.max(u);
        }
        assert!(worst <= 2.0, "worst {worst} ulp");
        // The eighths themselves, exact quadrant boundaries and libm's special values.
        for j in 0..=8 {
            let z = j as f64 / 8.0;
            assert!(ulps(atan2(z, 1.0), libm_atan2(z, 1.0)) <= 1.0);
        }
        let specials = [0.0, -0.0, 1.0, -1.0, f64::INFINITY, f64::NEG_INFINITY, f64::NAN, 1e-310, -1e-310];
        for &y in &specials {
            for &x in &specials {
                let (a, b) = (atan2(y, x), libm_atan2(y, x));
                assert!(a == b || (a.is_nan() && b.is_nan()) || ulps(a, b) <= 1.0, "atan2({y}, {x}) = {a}, libm {b}");
                assert_eq!(a.is_sign_negative(), b.is_sign_negative(), "sign of atan2({y}, {x})");
            }
        }
    }

    #[test]
    fn small_angle_sine_and_cosine_agree_with_libm() {
        let mut rng = ChaCha8Rng::seed_from_u64(8);
        for _ in 0..100_000 {
            let x = rng.gen_range(-SMALL_ANGLE..SMALL_ANGLE) * 10f64.powi(-rng.gen_range(0..8));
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
