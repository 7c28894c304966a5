//! The noise model shared by the estimators, in continuous-time units: every white noise is a
//! density (its unit times √s, or over √Hz), every time a time in seconds, so that a sensor sampled
//! faster is not trusted more. A sample of a white noise of density `N` averaged over its interval
//! `Δ` has the variance `N² / Δ` ([`per_sample_variance`]): the information per second, `1 / N²`,
//! is the same at every rate. The defaults were chosen per sample at the simulator's 100 Hz and are
//! those values times `√0.01 s`, so at 100 Hz the estimates are what they were.

use crate::math::real::Real;

/// The noise model and innovation gating that the Euler-angle filters (EKF, MPO) and the
/// error-state filters (ESKF, ESMPO) share. For the EKFs these are noise statistics; for the MPOs
/// the weights `Q` and `R` of their dual predictive-control design, in the same units. The
/// default is the Euler-angle filters'; the error-state filters change four entries. The
/// accelerometer's and magnetometer's noises are densities, converted to each sample's own
/// interval ([`per_sample_variance`]); the GPS's are per fix.
// The C interface (crates/ffi) hands this type to C as it is: hence a C layout.
#[repr(C)]
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct NoiseSettings {
    /// Estimate gyroscope biases (false: the paper's 3-state filter).
    pub gyro_bias: bool,
    /// Gyroscope white-noise density, rad/s/√Hz (angle random walk).
    pub gyro_noise: Real,
    /// Gyroscope bias random-walk density, rad/s/√s.
    pub bias_walk: Real,
    /// Noise density of the gravity direction (roll/pitch) from the accelerometer, rad·√s: one
    /// sample `Δ` s after the previous has the standard deviation `tilt_noise / √Δ`.
    pub tilt_noise: Real,
    /// Noise density of the heading (or field direction) from the magnetometer, rad·√s: one sample
    /// `Δ` s after the previous magnetometer sample (its own rate) has the standard deviation
    /// `heading_noise / √Δ`. Large for the Euler filters: the error of a calibrated magnetometer is
    /// mostly slow (residual distortion, disturbances), not white, so it must not outvote the GPS
    /// course (car) or the GPS acceleration in turns (aircraft); chosen on seeds 0-3 of both
    /// scenarios, distorted and calibrated as in `mpo-ahrs paper`, and undistorted (`bench/tune.py`).
    pub heading_noise: Real,
    /// GPS velocity noise per fix, m/s: the course's standard deviation is this over the ground
    /// speed, and the GPS acceleration's is `sqrt(2)` times this over the fix interval.
    pub course_noise: Real,
    /// Extra standard deviation of the GPS acceleration measurement, m/s^2 (vibration, model).
    pub accel_meas_noise: Real,
    /// Innovations beyond this many standard deviations are rejected (0 disables gating).
    pub gate_sigma: Real,
    /// Initial one-sigma uncertainty of roll and pitch, rad.
    pub init_tilt_sigma: Real,
    /// Initial one-sigma uncertainty of the heading, rad.
    pub init_heading_sigma: Real,
    /// Initial one-sigma uncertainty of each gyro bias, rad/s.
    pub init_bias_sigma: Real,
}

impl Default for NoiseSettings {
    fn default() -> Self {
        let deg = crate::math::real::consts::PI / 180.0;
        Self {
            gyro_bias: true,
            gyro_noise: 2.0 * deg / 60.0, // 2 °/√h
            bias_walk: 1e-5,
            tilt_noise: 0.2 * deg, // 2° per sample at 100 Hz
            heading_noise: 0.05,   // 0.5 rad per sample at 100 Hz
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
                (self.tilt_noise, "tilt_noise must be positive (rad·√s)"),
                (self.heading_noise, "heading_noise must be positive (rad·√s)"),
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

/// Per-sample variance of a measurement whose white noise has the density `density` (its unit
/// times √s), for a sample taken `dt` s after the previous one: `density² / dt`. The sample stands
/// for its interval, so a sensor twice as fast gets twice the samples at twice the variance, and
/// the same information per second.
#[inline]
pub fn per_sample_variance(density: Real, dt: Real) -> Real {
    density * density / dt
}

/// The typical sampling interval of one stream (s), for converting its noise densities: a
/// running average of the intervals seen, so that jitter and a single gap (which does not turn
/// its sample into the average of a longer interval) barely move it, while a stream at its own
/// rate (a magnetometer slower than the IMU) is measured from its second sample on.
#[derive(Clone, Copy, Debug)]
pub struct SampleInterval {
    last: Real,
    dt: Real,
    measured: bool,
}

impl SampleInterval {
    /// `guess` (s) is used until a second sample gives an interval.
    pub fn new(guess: Real) -> Self {
        Self { last: Real::NAN, dt: guess, measured: false }
    }

    /// Records a sample at `t` (s); returns the typical interval (s).
    pub fn tick(&mut self, t: Real) -> Real {
        let d = t - self.last;
        if d.is_finite() && d > 0.0 {
            if self.measured {
                // An interval beyond three typical ones counts as three: a gap moves the average
                // by a fifth at most, a lasting change of rate is followed within a few samples.
                self.dt = 0.9 * self.dt + 0.1 * d.min(3.0 * self.dt);
            } else {
                self.dt = d;
                self.measured = true;
            }
        }
        self.last = t;
        self.dt
    }

    /// The typical interval so far (s).
    pub fn get(&self) -> Real {
        self.dt
    }
}

/// The shortest span, s, over which a per-sample test judges a sensor (the accelerometer's
/// deviation at rest, the Euler filters' tilt gate): the interval of a 100 Hz stream, at which
/// the tests' thresholds were set. A faster stream's samples are averaged over this span first,
/// so that its white noise, larger per sample, and the number of samples a threshold is tried on
/// do not change the verdict; at 100 Hz and below each sample is judged alone.
pub const JUDGED_SPAN: Real = 0.01;

/// Sums of consecutive samples of a 3-vector until they span [`JUDGED_SPAN`].
#[derive(Clone, Copy, Debug, Default)]
pub struct SampleBlock {
    sum: [Real; 3],
    n: u32,
    span: Real,
}

impl SampleBlock {
    /// Adds the sample `x` standing for the interval `dt` (s); once the samples gathered span
    /// [`JUDGED_SPAN`] (to half an interval), returns their mean and span (s) and starts afresh.
    #[inline]
    pub fn add(&mut self, x: [Real; 3], dt: Real) -> Option<([Real; 3], Real)> {
        for (s, v) in self.sum.iter_mut().zip(x) {
            *s += v;
        }
        self.n += 1;
        self.span += dt;
        if self.span + 0.5 * dt < JUDGED_SPAN {
            return None;
        }
        let k = 1.0 / (self.n as Real);
        let out = ([self.sum[0] * k, self.sum[1] * k, self.sum[2] * k], self.span);
        *self = Self::default();
        Some(out)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The information a stream carries per second, `Σ 1/r` over one second of samples, is the
    /// density's `1/N²` at every rate.
    #[test]
    fn information_per_second_is_independent_of_rate() {
        let density = 0.0035;
        for hz in [10.0, 50.0, 100.0, 286.0, 1000.0] {
            let mut iv = SampleInterval::new(0.01);
            let mut info = 0.0;
            for k in 0..=(hz as usize) {
                let dt = iv.tick(k as Real / hz);
                if k > 0 {
                    info += 1.0 / per_sample_variance(density, dt);
                }
            }
            let expected = 1.0 / (density * density);
            assert!((info / expected - 1.0).abs() < 1e-9, "{hz} Hz: {info} vs {expected}");
        }
        // The defaults' conversion: the density times √0.01 s is the per-sample deviation at 100 Hz.
        let s = NoiseSettings::default();
        assert!((per_sample_variance(s.tilt_noise, 0.01).sqrt() - (2 as Real).to_radians()).abs() < 1e-15);
        assert!((per_sample_variance(s.heading_noise, 0.01).sqrt() - 0.5).abs() < 1e-15);
    }

    #[test]
    fn interval_follows_the_stream_and_not_its_gaps() {
        // A 10 Hz stream measured from its second sample, whatever the guess.
        let mut iv = SampleInterval::new(0.01);
        iv.tick(0.0);
        assert!((iv.tick(0.1) - 0.1).abs() < 1e-15);
        // A 2 s gap moves it by a fifth at most, and it comes back.
        let gap = iv.tick(2.1);
        assert!(gap > 0.1 && gap <= 0.12 + 1e-12, "{gap}");
        let mut t = 2.1;
        for _ in 0..100 {
            t += 0.1;
            iv.tick(t);
        }
        assert!((iv.get() - 0.1).abs() < 1e-6, "{}", iv.get());
        // A lasting change of rate (10 -> 1 Hz) is followed.
        for _ in 0..60 {
            t += 1.0;
            iv.tick(t);
        }
        assert!((iv.get() - 1.0).abs() < 0.01, "{}", iv.get());
        // Repeated or backward stamps leave it alone.
        assert_eq!(iv.tick(t), iv.get());
    }

    /// Each sample alone at 100 Hz and below; ten at 1 kHz, three at 286 Hz.
    #[test]
    fn samples_are_judged_over_the_same_span_at_every_rate() {
        for (hz, n) in [(50.0, 1), (100.0, 1), (286.0, 3), (1000.0, 10)] {
            let mut b = SampleBlock::default();
            let dt = 1.0 / hz;
            let mut got = Vec::new();
            for k in 0..(3 * n) {
                if let Some((m, span)) = b.add([k as Real, 1.0, -2.0], dt) {
                    got.push((k, m, span));
                }
            }
            assert_eq!(got.len(), 3, "{hz} Hz: {got:?}");
            for (j, (k, m, span)) in got.iter().enumerate() {
                assert_eq!(*k, (j + 1) * n - 1, "{hz} Hz");
                let mean = (j * n) as Real + (n as Real - 1.0) / 2.0;
                assert!((m[0] - mean).abs() < 1e-12 && m[1] == 1.0 && m[2] == -2.0, "{hz} Hz: {m:?}");
                assert!((span - n as Real * dt).abs() < 1e-12);
            }
        }
    }
}
