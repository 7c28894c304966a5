//! The noise model shared by the estimators.

/// The noise model and innovation gating that the Euler-angle filters (EKF, MPO) and the
/// error-state filters (ESKF, ESMPO) share. For the EKFs these are noise statistics; for the MPOs
/// the weights `Q` and `R` of their dual predictive-control design, in the same units. The
/// default is the Euler-angle filters'; the error-state filters change four entries.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct NoiseSettings {
    /// Estimate gyroscope biases (false: the paper's 3-state filter).
    pub gyro_bias: bool,
    /// Gyroscope white-noise density, rad/s/√Hz (angle random walk).
    pub gyro_noise: f64,
    /// Gyroscope bias random-walk density, rad/s/√s.
    pub bias_walk: f64,
    /// Standard deviation of the gravity direction (roll/pitch) from one accelerometer sample, rad.
    pub tilt_noise: f64,
    /// Standard deviation of the heading (or field direction) from one magnetometer sample, rad.
    /// Large for the Euler filters: the error of a calibrated magnetometer is mostly slow
    /// (residual distortion, disturbances), not white, so at 100 Hz it must not outvote the GPS
    /// course (car) or the GPS acceleration in turns (aircraft); chosen on seeds 0-3 of both
    /// scenarios, distorted and calibrated as in `mpo-ahrs paper`, and undistorted (`bench/tune.py`).
    pub heading_noise: f64,
    /// GPS velocity noise, m/s: the course's standard deviation is this over the ground speed,
    /// and the GPS acceleration's is `sqrt(2)` times this over the fix interval.
    pub course_noise: f64,
    /// Extra standard deviation of the GPS acceleration measurement, m/s^2 (vibration, model).
    pub accel_meas_noise: f64,
    /// Innovations beyond this many standard deviations are rejected (0 disables gating).
    pub gate_sigma: f64,
    /// Initial one-sigma uncertainty of roll and pitch, rad.
    pub init_tilt_sigma: f64,
    /// Initial one-sigma uncertainty of the heading, rad.
    pub init_heading_sigma: f64,
    /// Initial one-sigma uncertainty of each gyro bias, rad/s.
    pub init_bias_sigma: f64,
}

impl Default for NoiseSettings {
    fn default() -> Self {
        let deg = core::f64::consts::PI / 180.0;
        Self {
            gyro_bias: true,
            gyro_noise: 2.0 * deg / 60.0, // 2 °/√h
            bias_walk: 1e-5,
            tilt_noise: 2.0 * deg,
            heading_noise: 0.5,
            course_noise: 0.2,
            accel_meas_noise: 0.05,
            gate_sigma: 5.0,
            init_tilt_sigma: 2.0 * deg,
            init_heading_sigma: 5.0 * deg,
            init_bias_sigma: 0.5 * deg,
        }
    }
}

impl NoiseSettings {
    /// Checks every value, naming the first invalid one.
    pub fn validate(&self) -> Result<(), &'static str> {
        crate::ranges::check_ranges(
            &[
                (self.gyro_noise, "gyro_noise must be positive (rad/s/√Hz)"),
                (self.tilt_noise, "tilt_noise must be positive (rad)"),
                (self.heading_noise, "heading_noise must be positive (rad)"),
                (self.course_noise, "course_noise must be positive (m/s)"),
                (self.accel_meas_noise, "accel_meas_noise must be positive (m/s^2)"),
                (self.init_tilt_sigma, "init_tilt_sigma must be positive (rad)"),
                (self.init_heading_sigma, "init_heading_sigma must be positive (rad)"),
            ],
            &[
                (self.bias_walk, "bias_walk must be non-negative (rad/s/√s)"),
                (self.gate_sigma, "gate_sigma must be non-negative"),
                (self.init_bias_sigma, "init_bias_sigma must be non-negative (rad/s)"),
            ],
        )
    }
}
