//! The life of a filter that both families share: it starts from the first accelerometer sample
//! that can be levelled, holds a magnetometer sample that arrives before that start, takes its
//! heading from the first heading source after it, and restarts the same way after an IMU
//! outage (the motion during the outage is unknown), keeping the gyro bias.

use crate::math::real::Real;
use nalgebra::{Matrix6, Vector3, Vector6};

use crate::math::fmath::fabs;
use crate::model::noise::NoiseSettings;

/// Initial tilt uncertainty (rad) when the first samples show motion: the levelled attitude may
/// then be off by the acceleration's tilt, so it must not be trusted enough to gate out the
/// measurements that correct it.
pub const MOVING_START_TILT_SIGMA: Real = 0.5;

/// Where a filter is in its life.
#[derive(Clone, Copy, Debug, Default)]
pub struct Lifecycle {
    /// Started (levelled) and propagating.
    pub initialised: bool,
    /// The heading was set by a magnetometer or course sample since the (re)start.
    pub heading_set: bool,
    /// A magnetometer sample that arrived before the start, used at the start.
    pub pending_mag: Option<Vector3<Real>>,
}

impl Lifecycle {
    /// Whether an IMU interval `dt` (s) longer than `max_gap` ends the run so far; if so the
    /// filter is to start afresh from the next sample that can be levelled.
    pub fn restart_after_gap(&mut self, dt: Real, max_gap: Real) -> bool {
        if self.initialised && dt > max_gap {
            self.initialised = false;
            self.heading_set = false;
            return true;
        }
        false
    }

    /// Keeps a magnetometer sample that arrived before the start (the latest one); true if it
    /// was kept, i.e. the filter cannot use it yet.
    pub fn hold_mag(&mut self, mag: &Vector3<Real>) -> bool {
        if self.initialised {
            return false;
        }
        self.pending_mag = Some(*mag);
        true
    }
}

/// The covariance at a (re)start from the levelled accelerometer: the settings' initial
/// uncertainties, with the tilt's at least [`MOVING_START_TILT_SIGMA`] when the first sample
/// shows motion (specific force off gravity by more than 0.5 m/s^2 or a turn rate above
/// 0.1 rad/s).
pub fn initial_covariance(noise: &NoiseSettings, gravity: Real, gyro: &Vector3<Real>, accel: &Vector3<Real>) -> Matrix6<Real> {
    let (mut ti, hi, bi) = (noise.init_tilt_sigma, noise.init_heading_sigma, noise.init_bias_sigma);
    if fabs(accel.norm() - gravity) > 0.5 || gyro.norm() > 0.1 {
        ti = ti.max(MOVING_START_TILT_SIGMA);
    }
    let bias_var = if noise.gyro_bias { bi * bi } else { 0.0 };
    Matrix6::from_diagonal(&Vector6::new(ti * ti, ti * ti, hi * hi, bias_var, bias_var, bias_var))
}

/// A filter's whole state between two samples: attitude, gyro bias, covariance and the memory
/// of its aiding, gates and monitors, with the settings it ran under. A filter of the same
/// settings given it continues exactly, bit for bit, as the one it was taken from (a restart
/// from a stored state, a filter run ahead and wound back). A plain copy without heap memory
/// for the EKF and ESKF; the MPOs' carries their gain design.
#[derive(Clone, Copy, Debug)]
pub struct State<F>(pub(crate) F);

impl<F> State<F> {
    /// The filter as it was when the state was taken: its attitude, bias and covariance.
    pub fn filter(&self) -> &F {
        &self.0
    }
}

/// Why [`State`] is refused by a filter of other settings.
pub const OTHER_SETTINGS: &str = "the state was taken from a filter with other settings";
/// Why a heading cannot be set yet.
pub const NOT_STARTED: &str = "the filter has not started (no accelerometer sample levelled yet): there is no attitude to set the heading of";

/// Refuses a heading that is not finite, or one set before the start.
pub(crate) fn check_yaw(yaw: Real, life: &Lifecycle) -> Result<(), &'static str> {
    if !yaw.is_finite() {
        return Err("the heading must be finite (rad)");
    }
    if !life.initialised {
        return Err(NOT_STARTED);
    }
    Ok(())
}

/// The steering calls both families share, for an `impl` of a filter with fields `s`
/// (settings), `corr` (its correction, with `fresh` and `same_settings`) and `life`.
macro_rules! steering_calls {
    () => {
        /// Whether the filter has started (levelled its first accelerometer sample).
        pub fn started(&self) -> bool {
            self.life.initialised
        }

        /// Back to the un-started state of a new filter with the same settings.
        pub fn reset(&mut self) {
            // The settings passed validation when the filter was made.
            if let Ok(fresh) = Self::with_correction(self.s, self.corr.fresh()) {
                *self = fresh;
            }
        }

        /// The whole state, to restore with [`set_state`](Self::set_state).
        pub fn state(&self) -> $crate::filter::lifecycle::State<Self> {
            $crate::filter::lifecycle::State(self.clone())
        }

        /// Restores a state taken with [`state`](Self::state) from a filter of the same
        /// settings: from here on the filter gives exactly the output that one gave.
        pub fn set_state(&mut self, st: &$crate::filter::lifecycle::State<Self>) -> Result<(), &'static str> {
            if st.0.s != self.s || !st.0.corr.same_settings(&self.corr) {
                return Err($crate::filter::lifecycle::OTHER_SETTINGS);
            }
            *self = st.0.clone();
            Ok(())
        }
    };
}
pub(crate) use steering_calls;
