//! Range checks of settings: the first invalid value is named.

use crate::math::real::Real;

/// `Err` with the message of the first value that is not finite and positive (first list) or not
/// finite and non-negative (second list).
pub fn check_ranges(positive: &[(Real, &'static str)], non_negative: &[(Real, &'static str)]) -> Result<(), &'static str> {
    for &(v, msg) in positive {
        if !(v.is_finite() && v > 0.0) {
            return Err(msg);
        }
    }
    for &(v, msg) in non_negative {
        if !(v.is_finite() && v >= 0.0) {
            return Err(msg);
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use crate::math::real::Real;
    use super::check_ranges;

    #[test]
    fn names_the_first_bad_value() {
        assert_eq!(check_ranges(&[(1.0, "a"), (0.0, "b")], &[(0.0, "c")]), Err("b"));
        assert_eq!(check_ranges(&[(1.0, "a")], &[(0.0, "c"), (-1e-9, "d")]), Err("d"));
        assert_eq!(check_ranges(&[(Real::INFINITY, "a")], &[]), Err("a"));
        assert_eq!(check_ranges(&[], &[(Real::NAN, "c")]), Err("c"));
        assert_eq!(check_ranges(&[(2.0, "a")], &[(0.0, "c")]), Ok(()));
    }
}
