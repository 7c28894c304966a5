//! The Euler-angle attitude filter of the paper (state `x = (phi, theta, psi, b_x, b_y, b_z)`),
//! generic over how a measurement corrects the state: the EKF's covariance-based correction
//! ([`crate::filter::euler::ekf`]) or the Model Predictive Observer's gain ([`crate::filter::euler::mpo`]).
//!
//! Everything else is shared here: exact propagation of the mean through the quaternion
//! exponential (no forward-Euler error at high rates, no singularity at ±90°), initialisation
//! from the first accelerometer/magnetometer samples, the measurements of [`crate::aiding::gps`]
//! (levelled roll/pitch, calibrated heading, GPS course, GPS acceleration), wrapped angle
//! innovations, and innovation gating. With `gyro_bias = false` the bias states stay at zero:
//! the paper's 3-state filter.

pub mod ekf;
// The MPO designs its gain online, again whenever the linearisation has changed enough
// (`GainPolicy`), with the heap-based design of `observer`; a fixed precomputed gain would be
// another filter (no longer following the attitude-dependent model), so it needs `design`.
#[cfg(feature = "design")]
pub mod mpo;

use crate::math::real::Real;
use nalgebra::{Matrix3, Matrix3x6, Matrix6, Vector3, Vector6};

use crate::aiding::heading_sources::HeadingSources;
use crate::aiding::gps::{Aiding, AidingSettings, VelocityDelta};
use crate::aiding::disturbance::{DisturbanceSettings, MagMonitor, MagVerdict};
use crate::aiding::gate::TimeoutGate;
use crate::driver::{Estimator, Output};
use crate::filter::gps_update::{update_gps, GpsAided};
use crate::filter::lifecycle::{self, initial_covariance, Lifecycle};
use crate::flags;
use crate::math::fmath::sqrt;
use crate::math::kinematics::{linearisation_sin_cos, propagate_quat};
use crate::math::rotation::euler_from_quat_near;
use crate::model::measurement::{has_heading, horizontal_field, horizontal_field_sin_cos, tilt_from_accel};
use crate::math::rotation::{skew, wrap_pi, Euler, EulerTrig};
use crate::model::noise::{per_sample_variance, NoiseSettings, SampleInterval};

/// Noise model and measurement handling shared by the EKF and the MPO. For the EKF these are
/// the Kalman filter's noise statistics; for the MPO they are the weights `Q` and `R` of the
/// dual predictive-control design, in the same units.
// The C interface (crates/ffi) hands this type to C as it is: hence a C layout.
#[repr(C)]
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct FilterSettings {
    pub aiding: AidingSettings,
    pub noise: NoiseSettings,
    /// A channel rejected by the gate for this long, s, is accepted again, so that a filter that
    /// has drifted away cannot lock itself out for good. 4 s for every vehicle: the car's yaw on
    /// the road impairments does not depend on it (tuning seeds 0-9, 400 s, EKF 0.356° / 0.357° /
    /// 0.356° at 2 / 4 / 8 s, over 30 s GPS outages 0.572° / 0.568° / 0.573°, MPO 0.811° at all
    /// three), while at 2 s the UMN Thor flight's MPO roll leaves its 2° bound (2.07° RMS).
    pub gate_timeout: Real,
    /// Online field-norm / dip gate of the magnetometer update ([`MagMonitor`]; only the
    /// `mag_*` entries are used: `mag_norm_tol` relative, `mag_dip_tol` rad, times in s). Off by
    /// default (`mag_rejection` false): a raw field's norm varies by tens of percent as the
    /// vehicle turns, so the gate is for a field-calibrated magnetometer (`estimate` turns it on
    /// with an ellipsoid or vector calibration).
    pub mag_gate: DisturbanceSettings,
    /// An IMU interval longer than this, s, is an outage: the filter restarts from the next
    /// sample ([`flags::IMU_GAP`]) instead of integrating that one gyro reading over the gap.
    pub max_imu_gap: Real,
}

impl Default for FilterSettings {
    fn default() -> Self {
        Self {
            aiding: AidingSettings::default(),
            noise: NoiseSettings::default(),
            gate_timeout: 4.0,
            mag_gate: DisturbanceSettings { mag_rejection: false, ..Default::default() },
            max_imu_gap: 1.0,
        }
    }
}

impl FilterSettings {
    /// Checks every value, naming the first invalid one.
    pub fn validate(&self) -> Result<(), &'static str> {
        self.aiding.validate()?;
        self.mag_gate.validate()?;
        self.noise.validate()?;
        crate::ranges::check_ranges(
            &[(self.max_imu_gap, "max_imu_gap must be positive (s)")],
            &[(self.gate_timeout, "gate_timeout must be non-negative (s)")],
        )
    }
}

/// How measurements correct the state: the part in which the EKF and the MPO differ.
pub trait Correction {
    /// Starts from the initial covariance `p0`.
    fn init(&mut self, s: &FilterSettings, p0: &Matrix6<Real>);
    /// The heading was set outright with variance `var`: forget its correlations.
    fn reset_heading(&mut self, var: Real);
    /// The gyro bias about the body z axis is unknown again to the variance `var`: forget its
    /// correlations. The EKF's; the MPO's gain is designed from its model, not from this
    /// covariance, which would only widen its gates.
    fn reset_heading_bias(&mut self, _var: Real) {}
    /// Time update over `dt` at the attitude `e` (before the step) with the bias-corrected body
    /// rate `w`; returns status flags (e.g. a failed gain computation).
    fn predict(&mut self, s: &FilterSettings, e: &Euler, w: &Vector3<Real>, dt: Real) -> u32;
    /// [`predict`](Self::predict) given the linearisation `(E, J)` of the Euler kinematics at
    /// `e` and `w` ([`crate::math::kinematics::linearisation`]), which the filter has evaluated
    /// already; by default it is evaluated again.
    fn predict_linearised(&mut self, s: &FilterSettings, e: &Euler, _em: &Matrix3<Real>, _j: &Matrix3<Real>, w: &Vector3<Real>, dt: Real) -> u32 {
        self.predict(s, e, w, dt)
    }
    /// The covariance used for gating and reported as uncertainty.
    fn covariance(&self) -> &Matrix6<Real>;
    /// State increment for a direct measurement of state `i` (0 roll, 1 pitch, 2 yaw) with
    /// innovation `nu`, variance `r`, arriving every `dt_meas` seconds.
    fn scalar(&mut self, s: &FilterSettings, i: usize, nu: Real, r: Real, dt_meas: Real) -> Vector6<Real>;
    /// A measurement of state `i` arrived (every `dt_meas` seconds) but was withheld, by a
    /// disturbance test or the gate: the measurement is there, only not trusted for now, which
    /// the MPO's design must tell from a measurement that does not come at all.
    fn withheld(&mut self, _i: usize, _dt_meas: Real) {}
    /// State increment for a vector measurement `nu ≈ H δx` with isotropic variance `r`,
    /// arriving every `dt_meas` seconds; `None` if it cannot be used.
    fn vector(&mut self, s: &FilterSettings, h: &Matrix3x6<Real>, nu: &Vector3<Real>, r: Real, dt_meas: Real) -> Option<Vector6<Real>>;
    /// The correction of a new filter of the same settings ([`EulerFilter::reset`]).
    fn fresh(&self) -> Self
    where
        Self: Sized;
    /// Whether `other` was made with the same settings of its own (the MPO's design), beyond
    /// the [`FilterSettings`] the filter compares.
    fn same_settings(&self, other: &Self) -> bool;
}

const TILT: usize = 0;
const HEADING: usize = 1;
const COURSE: usize = 2;
const GPS_ACCEL: usize = 3;

#[derive(Clone, Copy, Debug)]
pub struct EulerFilter<C: Correction> {
    s: FilterSettings,
    aiding: Aiding,
    corr: C,
    x: Vector6<Real>,
    t: Real,
    life: Lifecycle,
    mag_monitor: MagMonitor,
    /// The magnetometer judged against the course, and its online calibration.
    sources: HeadingSources,
    /// Latest bias-corrected gyro reading, rad/s (the monitor's turn rate).
    rate: Vector3<Real>,
    gates: [TimeoutGate; 4],
    /// Typical intervals of the accelerometer, magnetometer and GPS streams, each its own.
    intervals: [SampleInterval; 3],
    flags: u32,
    /// Sines and cosines of the attitude, brought up to date where they are needed.
    trig: EulerTrig,
}

impl<C: Correction> EulerFilter<C> {
    pub fn with_correction(settings: FilterSettings, corr: C) -> Result<Self, &'static str> {
        settings.validate()?;
        Ok(Self {
            s: settings,
            aiding: Aiding::new(settings.aiding),
            corr,
            x: Vector6::zeros(),
            t: 0.0,
            life: Lifecycle::default(),
            mag_monitor: MagMonitor::default(),
            sources: HeadingSources::new(settings.aiding.heading_sources, settings.aiding.heading_correction, settings.aiding.declination),
            rate: Vector3::zeros(),
            gates: [TimeoutGate::default(); 4],
            intervals: [SampleInterval::new(0.01), SampleInterval::new(0.01), SampleInterval::new(1.0)],
            flags: 0,
            trig: EulerTrig::new(&Euler::default()),
        })
    }

    pub fn settings(&self) -> &FilterSettings {
        &self.s
    }

    pub fn correction(&self) -> &C {
        &self.corr
    }

    /// The verdict on the magnetometer and its online calibration.
    pub fn heading_sources(&self) -> &HeadingSources {
        &self.sources
    }

    pub fn euler(&self) -> Euler {
        Euler::new(self.x[0], self.x[1], self.x[2])
    }

    pub fn covariance(&self) -> &Matrix6<Real> {
        self.corr.covariance()
    }

    /// The sines and cosines of the current attitude.
    fn trig(&mut self) -> &EulerTrig {
        self.trig.sync(&Euler::new(self.x[0], self.x[1], self.x[2]));
        &self.trig
    }

    fn initialise(&mut self, t: Real, gyro: &Vector3<Real>, accel: &Vector3<Real>) {
        let (roll, pitch) = tilt_from_accel(accel);
        // The gyro bias (zero at the start) is kept by a restart after an IMU outage: a slow
        // quantity that the outage does not change.
        self.x = Vector6::new(roll, pitch, 0.0, self.x[3], self.x[4], self.x[5]);
        let p0 = initial_covariance(&self.s.noise, self.s.aiding.gravity, gyro, accel);
        self.corr.init(&self.s, &p0);
        self.t = t;
        self.life.initialised = true;
        if let Some(m) = self.life.pending_mag.take().filter(|_| self.sources.mag_usable()) {
            let m = self.sources.corrected(&m);
            let (hx, hy) = horizontal_field(&m, roll, pitch);
            if has_heading(hx, hy, m.norm_squared()) {
                self.set_heading(self.aiding.heading(&m, roll, pitch));
            }
        }
    }

    /// Sets the heading outright (first magnetometer or course sample): an initial guess of
    /// zero carries no information to keep.
    fn set_heading(&mut self, yaw: Real) {
        self.x[2] = wrap_pi(yaw);
        self.corr.reset_heading(self.s.noise.init_heading_sigma * self.s.noise.init_heading_sigma);
        self.life.heading_set = true;
    }

    fn apply(&mut self, dx: &Vector6<Real>) {
        self.x += dx;
        self.x[0] = wrap_pi(self.x[0]);
        self.x[2] = wrap_pi(self.x[2]);
        if !self.s.noise.gyro_bias {
            self.x.fixed_rows_mut::<3>(3).fill(0.0);
        }
    }

    /// Gated direct measurement of state `i`.
    fn measure(&mut self, t: Real, i: usize, nu: Real, r: Real, dt_meas: Real, gate: usize) -> bool {
        let s = self.corr.covariance()[(i, i)] + r;
        if !self.gates[gate].pass(t, nu * nu / s, self.s.noise.gate_sigma, self.s.gate_timeout) {
            self.corr.withheld(i, dt_meas);
            return false;
        }
        let dx = self.corr.scalar(&self.s, i, nu, r, dt_meas);
        self.apply(&dx);
        true
    }

    /// The GPS acceleration update: `nu = φ × f̄_n = −[f̄_n×] M δe`, where `M` maps Euler-angle
    /// corrections to the NED rotation vector (columns: the roll axis `Rz Ry e1`, the pitch
    /// axis `Rz e2`, and `e3`).
    fn velocity_delta_update(&mut self, t: Real, d: &VelocityDelta) -> bool {
        let (pitch, yaw) = (self.trig().pitch(), self.trig.yaw());
        let (st, ct) = (pitch.sin, pitch.cos);
        let (sp, cp) = (yaw.sin, yaw.cos);
        let m = Matrix3::new(ct * cp, -sp, 0.0, ct * sp, cp, 0.0, -st, 0.0, 1.0);
        let mut h = Matrix3x6::zeros();
        h.fixed_view_mut::<3, 3>(0, 0).copy_from(&(-skew(&d.f_mean_n) * m));
        if d.vertical_weight != 1.0 {
            h.row_mut(2).scale_mut(d.vertical_weight);
        }
        let r = d.variance(self.s.noise.course_noise, self.s.noise.accel_meas_noise);
        let sm = h * self.corr.covariance() * h.transpose() + Matrix3::identity() * r;
        let Some(s_inv) = sm.try_inverse() else { return false };
        let m2 = (d.nu.transpose() * s_inv * d.nu)[0];
        if !self.gates[GPS_ACCEL].pass(t, m2, self.s.noise.gate_sigma, self.s.gate_timeout) {
            return false;
        }
        match self.corr.vector(&self.s, &h, &d.nu, r, d.dt) {
            Some(dx) => {
                self.apply(&dx);
                true
            }
            None => false,
        }
    }
}

/// The calls that steer a running filter: reset, set the heading, take and restore the state.
impl<C: Correction + Clone> EulerFilter<C> {
    /// Gyroscope bias estimate, rad/s (body).
    pub fn gyro_bias(&self) -> Vector3<Real> {
        Vector3::new(self.x[3], self.x[4], self.x[5])
    }

    lifecycle::steering_calls!();

    /// Sets the heading (yaw, rad, NED) outright, keeping roll, pitch and the gyro bias, with
    /// the uncertainty `init_heading_sigma` (its correlations dropped); a magnetometer or course
    /// sample no longer starts the heading, it corrects it. Refused before the start.
    pub fn set_yaw(&mut self, yaw: Real) -> Result<(), &'static str> {
        lifecycle::check_yaw(yaw, &self.life)?;
        self.set_heading(yaw);
        Ok(())
    }
}

impl<C: Correction> GpsAided for EulerFilter<C> {
    fn aiding(&mut self) -> &mut Aiding {
        &mut self.aiding
    }
    fn lifecycle(&self) -> &Lifecycle {
        &self.life
    }
    fn heading_sources(&mut self) -> &mut HeadingSources {
        &mut self.sources
    }
    fn add_flags(&mut self, f: u32) {
        self.flags |= f;
    }
    fn attitude(&mut self) -> Matrix3<Real> {
        self.trig().dcm()
    }
    fn heading(&mut self) -> Real {
        self.x[2]
    }
    fn gps_interval(&mut self, t: Real) -> Real {
        self.intervals[COURSE].tick(t)
    }
    fn set_heading_to(&mut self, yaw: Real) {
        // A heading that was set and is set again from the course: the magnetometer that steered
        // it is refuted. The bias about the vertical (a car's body z) was learned against that
        // magnetometer's heading as well, by as much as its turn-dependent error asked for, and
        // is as wrong: kept at its small variance it would turn the restarted heading away
        // faster than the course (a few degrees per fix) pulls it back.
        let refuted = self.life.heading_set && !self.sources.mag_usable();
        self.set_heading(yaw);
        if refuted && self.s.noise.gyro_bias {
            let sb = self.s.noise.init_bias_sigma;
            self.corr.reset_heading_bias(sb * sb);
        }
    }
    fn reset_heading_variance(&mut self, var: Real) {
        self.corr.reset_heading(var);
    }
    fn measure_velocity_delta(&mut self, t: Real, d: &VelocityDelta) -> bool {
        self.velocity_delta_update(t, d)
    }
    fn tilt_variance(&self) -> Real {
        let p = self.corr.covariance();
        0.5 * (p[(0, 0)] + p[(1, 1)])
    }
    fn measure_course(&mut self, t: Real, nu: Real, r: Real, dt: Real) -> bool {
        self.measure(t, 2, nu, r, dt, COURSE)
    }
    fn course_noise(&self) -> Real {
        self.s.noise.course_noise
    }
    fn accel_meas_noise(&self) -> Real {
        self.s.noise.accel_meas_noise
    }
}

impl<C: Correction> Estimator for EulerFilter<C> {
    fn update_imu(&mut self, t: Real, gyro: &Vector3<Real>, accel: &Vector3<Real>) {
        let dt = t - self.t;
        let dt_tilt = self.intervals[TILT].tick(t);
        if self.life.restart_after_gap(dt, self.s.max_imu_gap) {
            self.flags |= flags::IMU_GAP;
        }
        if !self.life.initialised {
            if self.s.aiding.can_level(accel) {
                self.initialise(t, gyro, accel);
            }
            return;
        }
        let w = gyro - Vector3::new(self.x[3], self.x[4], self.x[5]);
        self.rate = w;
        if dt > 0.0 {
            let e = self.euler();
            let tr = *self.trig();
            let (em, j, saturated) = linearisation_sin_cos(tr.roll(), tr.pitch(), &w);
            self.flags |= self.corr.predict_linearised(&self.s, &e, &em, &j, &w, dt);
            if saturated {
                self.flags |= flags::PITCH_SATURATED;
            }
            let e2 = euler_from_quat_near(&propagate_quat(&tr.quat(), &w, dt), &tr);
            self.x[0] = e2.roll;
            self.x[1] = e2.pitch;
            self.x[2] = e2.yaw;
        }
        self.t = t;
        // The sines and cosines still hold the attitude before the step: close to the levelled one.
        match self.aiding.tilt_near(t, &w, accel, self.x[0], self.x[1], &self.trig) {
            Some(tilt) => {
                if tilt.compensated {
                    self.flags |= flags::ACCEL_COMPENSATED;
                }
                let r = per_sample_variance(self.s.noise.tilt_noise, dt_tilt) * tilt.variance_scale;
                // Roll and pitch are gated together: a disturbance shows in both.
                let nu_r = wrap_pi(tilt.roll - self.x[0]);
                let nu_p = tilt.pitch - self.x[1];
                let p = self.corr.covariance();
                let m2 = nu_r * nu_r / (p[(0, 0)] + r) + nu_p * nu_p / (p[(1, 1)] + r);
                if self.gates[TILT].pass(t, m2, self.s.noise.gate_sigma, self.s.gate_timeout) {
                    let dx = self.corr.scalar(&self.s, 0, nu_r, r, dt_tilt);
                    self.apply(&dx);
                    let nu_p = tilt.pitch - self.x[1];
                    let dx = self.corr.scalar(&self.s, 1, nu_p, r, dt_tilt);
                    self.apply(&dx);
                    self.flags |= flags::ACCEL_USED;
                } else {
                    self.corr.withheld(0, dt_tilt);
                    self.flags |= flags::ACCEL_GATED;
                }
            }
            None => {
                if !self.aiding.accel_set_aside(t) {
                    self.corr.withheld(0, dt_tilt);
                }
                self.flags |= flags::ACCEL_REJECTED;
            }
        }
        if self.aiding.wants_record() {
            let c_bn = self.trig().dcm();
            self.aiding.record(t, accel, &c_bn, &w, dt);
        }
    }

    fn update_mag(&mut self, t: Real, mag: &Vector3<Real>) {
        if !self.s.aiding.use_mag {
            return;
        }
        if self.life.hold_mag(mag) {
            return;
        }
        let dt_mag = self.intervals[HEADING].tick(t);
        let (roll, pitch) = (self.trig().roll(), self.trig.pitch());
        let down = Vector3::new(-pitch.sin, roll.sin * pitch.cos, roll.cos * pitch.cos);
        let (mag, published) = self.sources.correct_mag(t, mag, &down, &self.rate, &mut self.mag_monitor, &mut self.life.heading_set);
        let mag = &mag;
        let (hx, hy) = horizontal_field_sin_cos(mag, roll, pitch);
        if !has_heading(hx, hy, mag.norm_squared()) {
            self.flags |= MagVerdict::Disturbed.flags().0;
            return;
        }
        self.sources.on_mag(t, hx, hy, self.x[2]);
        if !self.sources.mag_usable() {
            // Not withheld: a magnetometer the course has refuted leaves the MPO's design.
            self.flags |= flags::MAG_INCONSISTENT;
            return;
        }
        let yaw = match self.sources.learned_heading(hx, hy) {
            Some(learned) => learned,
            None => self.aiding.heading_sin_cos(mag, roll, pitch),
        };
        let verdict = if self.s.mag_gate.mag_rejection {
            let m_n = self.trig().dcm() * mag;
            self.mag_monitor.check(&self.s.mag_gate, t, &m_n, self.rate.norm())
        } else {
            MagVerdict::Accepted
        };
        if !self.life.heading_set || published {
            // A first heading, or the first from a field without its hard iron: set outright.
            self.set_heading(yaw);
            return;
        }
        let (verdict_flags, skip) = verdict.flags();
        self.flags |= verdict_flags;
        if skip {
            self.corr.withheld(2, dt_mag);
            return;
        }
        let r = per_sample_variance(self.sources.mag_heading_noise(self.s.noise.heading_noise), dt_mag);
        if self.measure(t, 2, wrap_pi(yaw - self.x[2]), r, dt_mag, HEADING) {
            self.flags |= flags::MAG_USED;
        } else {
            self.flags |= flags::MAG_GATED;
        }
    }

    fn update_gps(&mut self, t: Real, lla: &Vector3<Real>, vel_ned: &Vector3<Real>) {
        update_gps(self, t, lla, vel_ned);
    }

    fn take_output(&mut self) -> Output {
        let e = self.euler();
        let q = self.trig().quat();
        let mut f = core::mem::take(&mut self.flags);
        if !self.life.initialised {
            f |= flags::NOT_INITIALISED;
        }
        if !self.life.heading_set {
            f |= flags::HEADING_UNINITIALISED;
        }
        let p = self.corr.covariance();
        Output {
            quat: [q.w, q.i, q.j, q.k],
            euler: [e.roll, e.pitch, e.yaw],
            gyro_bias: [self.x[3], self.x[4], self.x[5]],
            sigma: [sqrt(p[(0, 0)].max(0.0)), sqrt(p[(1, 1)].max(0.0)), sqrt(p[(2, 2)].max(0.0))],
            flags: f,
        }
    }
}
