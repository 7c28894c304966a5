//! Innovation gates: a chi-square test of one measurement channel that stops rejecting after a
//! while, so that a filter that has drifted cannot lock itself out.

/// Chi-square gate of one measurement channel that stops rejecting after `timeout` s of
/// consecutive rejections.
#[derive(Clone, Copy, Debug, Default)]
pub struct TimeoutGate {
    rejected_since: Option<f64>,
}

impl TimeoutGate {
    /// Whether a squared Mahalanobis distance `m2` passes `sigma` standard deviations at `t`
    /// (`sigma` 0 disables the gate).
    pub fn pass(&mut self, t: f64, m2: f64, sigma: f64, timeout: f64) -> bool {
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

/// Chi-square gate of one measurement channel that stops rejecting after `recover` consecutive
/// rejections.
#[derive(Clone, Copy, Debug, Default)]
pub struct CountGate {
    rejected: u32,
}

impl CountGate {
    /// Whether a squared Mahalanobis distance `m2` passes; counts rejections.
    pub fn pass(&mut self, m2: f64, sigma: f64, recover: u32) -> bool {
        if sigma <= 0.0 || m2 <= sigma * sigma || self.rejected >= recover {
            self.rejected = 0;
            true
        } else {
            self.rejected += 1;
            false
        }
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
}
