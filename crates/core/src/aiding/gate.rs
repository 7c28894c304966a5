//! The innovation gate of every measurement channel of every estimator: a chi-square test that
//! stops rejecting after a time, so that a filter that has drifted cannot lock itself out. The
//! time is in seconds, not a count of samples, so that a channel recovers after the same time
//! whatever its rate (a 1 Hz course and a 100 Hz accelerometer alike).

use crate::math::real::Real;

/// Chi-square gate of one measurement channel that stops rejecting after `timeout` s of
/// consecutive rejections.
#[derive(Clone, Copy, Debug, Default)]
pub struct TimeoutGate {
    rejected_since: Option<Real>,
}

impl TimeoutGate {
    /// Whether a squared Mahalanobis distance `m2` passes `sigma` standard deviations at `t`
    /// (`sigma` 0 disables the gate).
    pub fn pass(&mut self, t: Real, m2: Real, sigma: Real, timeout: Real) -> bool {
        if sigma <= 0.0 || m2 <= sigma * sigma {
            self.rejected_since = None;
            return true;
        }
        let since = *self.rejected_since.get_or_insert(t);
        if t - since >= timeout {
            self.rejected_since = None;
            return true;
        }
        false
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn gate_recovers_after_timeout() {
        let mut g = TimeoutGate::default();
        assert!(g.pass(0.0, 1.0, 3.0, 1.0));
        assert!(!g.pass(0.5, 100.0, 3.0, 1.0));
        assert!(g.pass(1.5, 100.0, 3.0, 1.0));
        assert!(g.pass(1.6, 100.0, 0.0, 1.0));
    }

    #[test]
    fn gate_recovery_is_a_time_whatever_the_rate() {
        // A channel rejected for good: at 1 Hz and at 100 Hz it is let through after the same
        // 2 s, then rejected again for the next 2 s.
        for rate in [1.0, 100.0] {
            let mut g = TimeoutGate::default();
            let passed: Vec<Real> = (0..(10.0 * rate) as usize)
                .map(|k| k as Real / rate)
                .filter(|&t| g.pass(t, 1e6, 5.0, 2.0))
                .collect();
            assert!(passed.len() >= 3, "rate {rate}: {passed:?}");
            // The first rejection starts the clock; the next sample after the pass starts it again.
            assert!((passed[0] - 2.0).abs() <= 1.0 / rate + 1e-9, "rate {rate}: {passed:?}");
            for w in passed.windows(2) {
                assert!((w[1] - w[0] - 2.0 - 1.0 / rate).abs() <= 1.0 / rate + 1e-9, "rate {rate}: {passed:?}");
            }
        }
        // An innovation within the gate always passes and ends a rejected run.
        let mut g = TimeoutGate::default();
        assert!(!g.pass(0.0, 30.0, 5.0, 2.0));
        assert!(g.pass(1.0, 24.0, 5.0, 2.0));
        assert!(!g.pass(2.5, 30.0, 5.0, 2.0));
        assert!(!g.pass(4.0, 30.0, 5.0, 2.0));
        assert!(g.pass(4.5, 30.0, 5.0, 2.0));
    }
}
