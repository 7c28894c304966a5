//! All-attitude error-state (multiplicative) estimators: the quaternion is the state, the filter
//! estimates its small error `φ` (a rotation vector in NED, `q_true = exp(φ/2) ⊗ q`) and the
//! gyro-bias error `δb` (body, rad/s). [`ErrorStateFilter`] is generic over how a measurement
//! corrects them: the error-state Kalman filter ([`Eskf`], covariance-based) or the error-state
//! Model Predictive Observer ([`crate::esmpo::Esmpo`], Kautz/LQR gain of the same model).
//!
//! Model: `φ̇ = −C δb − C n_g`, `δḃ = n_b` (`C = C_b^n`, white gyro noise `n_g`, bias walk
//! `n_b`), well conditioned at every attitude, unlike the Euler-angle form near pitch ±90°.
//! The mean is propagated exactly (`q ⊗ exp(ω dt / 2)`, [`propagate_quat`]).
//!
//! Measurements (all expressed as the NED error they observe, so `H` is a unit row or a 3×6
//! block):
//!
//! - gravity direction: the rotation taking the estimated direction of the specific force in
//!   NED to straight up is an exact measurement of the tilt part `(φ_N, φ_E)` at any attitude.
//!   The specific force is levelled by [`Aiding::tilt`] when GPS is fresh (kinematic
//!   acceleration removed), rotated into NED with the estimate and low-passed there
//!   (`accel_lp_tau`): it averages to gravity when the velocity is bounded. The filter's state
//!   is rotated with every attitude correction, so it always refers to the current estimate.
//!   The noise is inflated with the deviation of the filtered norm from `g`; beyond
//!   `accel_reject` the update is skipped until `accel_recover_time` has passed
//!   ([`crate::disturbance`]);
//! - magnetometer, heading only (default): the innovation is the heading of the field in the
//!   estimated NED frame against the calibrated reference ([`Aiding::heading`]), observing `φ_D`
//!   alone, and the update leaves the tilt rows out, so a disturbed field can never tilt roll
//!   and pitch; or, with `mag_vector`, the whole field direction against the learned reference
//!   (dip and declination), where the field is trusted. Samples whose norm or dip disagree with
//!   the learned field are rejected; a new field that stays consistent is accepted after
//!   `mag_accept_time`;
//! - at rest (detected from gyro and accelerometer), the low-passed gyro reading measures the
//!   bias directly;
//! - GPS: the course over ground as heading (when it is one) and the lag-free GPS acceleration
//!   measurement `Δv/Δt − g − mean(C f) = φ × f̄_n` ([`crate::aiding::VelocityDelta`]).

use nalgebra::{Matrix3, Matrix3x6, Matrix6, Quaternion, Vector3, Vector6};

use crate::aiding::{Aiding, AidingSettings, VelocityDelta, TRACK_AS_HEADING_SIGMA};
use crate::disturbance::{AccelRejection, DisturbanceSettings, MagMonitor, RestDetector, TimeoutGate};
use crate::driver::{flags, Estimator, Output};
use crate::fmath::{atan2, cos, sin, sqrt};
use crate::kinematics::propagate_quat;
use crate::measurement::{has_heading, tilt_from_accel};
use crate::settings::NoiseSettings;
use crate::rotation::{atan2_near, dcm_from_quat, euler_from_dcm, euler_from_dcm_near, quat_exp, quat_from_euler, skew, wrap_pi, Euler, EulerReference, SinCos};

/// Status bits beyond [`flags`]: rest detection of the error-state estimators, and the verdicts of
/// the magnetic field monitor (also set by the Euler filters' field gate, `FilterSettings::mag_gate`).
pub mod es_flags {
    /// Rest detected: the gyro reading measured the bias.
    pub const REST: u32 = 1 << 14;
    /// The magnetometer disagreed with the learned field (norm or dip), or had (next to) no
    /// horizontal part ([`crate::measurement::MIN_HORIZONTAL_FIELD`]), and was not used.
    pub const MAG_DISTURBED: u32 = 1 << 15;
    /// A new magnetic field was accepted as the reference.
    pub const MAG_NEW_FIELD: u32 = 1 << 16;
}

/// Noise model and measurement handling of the error-state estimators. For the EKF these are
/// noise statistics; for the MPO the weights `Q` and `R` of its design, in the same units.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct EsSettings {
    pub aiding: AidingSettings,
    pub disturbance: DisturbanceSettings,
    pub noise: NoiseSettings,
    /// Time constant of the low-pass filter of the specific force in NED, s (0: each sample
    /// as it is). Rotated into NED with the estimate, the specific force averages to gravity
    /// whenever the velocity stays bounded (hand-held motion, vibration), so the filtered
    /// direction measures the tilt without the acceleration that corrupts single samples.
    pub accel_lp_tau: f64,
    /// Use the whole magnetic field direction (tilt and heading) instead of the heading alone.
    pub mag_vector: bool,
    /// A channel rejected by the gate for this long, s, is accepted again.
    pub gate_timeout: f64,
    /// The output attitude is the estimate carried ahead by this time, s, at the rate of the
    /// latest gyro sample as integrated (bias-corrected; 0: the estimate itself). It compensates a known latency of the
    /// inertial samples against the true motion (a sensor's internal low-pass, a time offset
    /// to the reference system): causal, and the filter's own state is not changed.
    pub output_lead: f64,
    /// An IMU interval longer than this, s, is an outage: the filter restarts from the next
    /// sample ([`flags::IMU_GAP`]) instead of integrating that one gyro reading over the gap.
    pub max_imu_gap: f64,
}

impl Default for EsSettings {
    fn default() -> Self {
        Self {
            aiding: AidingSettings::default(),
            disturbance: DisturbanceSettings::default(),
            noise: NoiseSettings { gyro_noise: 0.005, tilt_noise: 0.08, heading_noise: 0.2, gate_sigma: 0.0, ..Default::default() },
            accel_lp_tau: 3.0,
            mag_vector: false,
            gate_timeout: 2.0,
            output_lead: 0.0,
            max_imu_gap: 1.0,
        }
    }
}

impl EsSettings {
    /// The settings with the disturbance settings changed by `f`.
    pub fn with_disturbance(mut self, f: impl FnOnce(&mut DisturbanceSettings)) -> Self {
        f(&mut self.disturbance);
        self
    }

    /// Checks every value, naming the first invalid one.
    pub fn validate(&self) -> Result<(), &'static str> {
        self.aiding.validate()?;
        self.disturbance.validate()?;
        self.noise.validate()?;
        crate::settings::check_ranges(
            &[(self.max_imu_gap, "max_imu_gap must be positive (s)")],
            &[
                (self.accel_lp_tau, "accel_lp_tau must be non-negative (s)"),
                (self.gate_timeout, "gate_timeout must be non-negative (s)"),
                (self.output_lead, "output_lead must be non-negative (s)"),
            ],
        )
    }
}

/// Error-state indices: `φ_N, φ_E, φ_D` (rad, NED), then the gyro bias (rad/s, body).
pub const HEADING: usize = 2;
pub const BIAS: usize = 3;

/// How measurements correct the error state: the part in which the ESKF and the ESMPO differ.
pub trait EsCorrection {
    /// Starts from the initial covariance `p0`.
    fn init(&mut self, s: &EsSettings, p0: &Matrix6<f64>);
    /// The heading was set outright with variance `var`: forget its correlations.
    fn reset_heading(&mut self, var: f64);
    /// Time update over `dt` at the attitude `c_bn` (before the step); returns status flags.
    fn predict(&mut self, s: &EsSettings, c_bn: &Matrix3<f64>, dt: f64) -> u32;
    /// Whether the heading is observed (a magnetometer or course has been seen): the MPO's
    /// design depends on it.
    fn set_heading_observed(&mut self, observed: bool);
    /// Covariance used for gating and reported as uncertainty.
    fn covariance(&self) -> &Matrix6<f64>;
    /// Error-state increment for a direct measurement of state `i` with innovation `nu`,
    /// variance `r`, arriving every `dt_meas` s, at the attitude `c_bn`. With `keep_tilt` the
    /// tilt states `φ_N, φ_E` are left as they are.
    #[allow(clippy::too_many_arguments)]
    fn scalar(&mut self, s: &EsSettings, c_bn: &Matrix3<f64>, i: usize, nu: f64, r: f64, dt_meas: f64, keep_tilt: bool) -> Vector6<f64>;
    /// Increment for a vector measurement `nu ≈ H δx` with isotropic variance `r`; `None` if it
    /// cannot be used.
    fn vector(&mut self, s: &EsSettings, c_bn: &Matrix3<f64>, h: &Matrix3x6<f64>, nu: &Vector3<f64>, r: f64, dt_meas: f64) -> Option<Vector6<f64>>;
}

/// Drops the correlations of the heading error and sets its variance.
pub fn forget_heading(p: &mut Matrix6<f64>, var: f64) {
    for j in 0..6 {
        p[(HEADING, j)] = 0.0;
        p[(j, HEADING)] = 0.0;
    }
    p[(HEADING, HEADING)] = var;
}

/// The unit specific-force direction (body) whose roll and pitch (by [`tilt_from_accel`]) are
/// `roll`, `pitch`: the exact inverse, so a levelled tilt from [`Aiding::tilt`] gives back the
/// levelled direction.
#[inline]
fn up_direction(roll: f64, pitch: f64) -> Vector3<f64> {
    let (sf, cf, st, ct) = (sin(roll), cos(roll), sin(pitch), cos(pitch));
    Vector3::new(st, -sf * ct, -cf * ct)
}

/// The tilt error `(φ_N, φ_E)` (rad) that rotates the direction `u` (unit, NED) onto straight up
/// `(0, 0, −1)`, exactly: `|φ|` is the angle between them.
#[inline]
fn tilt_error(u: &Vector3<f64>) -> (f64, f64) {
    // u × (0, 0, −1) = (−u_E, u_N, 0): horizontal, so the error has no heading part.
    let (ax, ay) = (-u[1], u[0]);
    let s = sqrt(ax * ax + ay * ay);
    let c = -u[2];
    // angle / s, by the series of atan(x)/x in x = s/c where it converges fast (errors below
    // 2°, x² < 1.3e-3: eight terms leave a remainder below 1e-23), atan2 beyond.
    const INV_ODD: [f64; 8] = [1.0, 1.0 / 3.0, 1.0 / 5.0, 1.0 / 7.0, 1.0 / 9.0, 1.0 / 11.0, 1.0 / 13.0, 1.0 / 15.0];
    let ratio = if c > 0.0 && s < 0.035 * c {
        let c_inv = 1.0 / c;
        let x = s * c_inv;
        let x2 = x * x;
        // Four terms suffice below x = 1/128 (remainder below 2e-17), the usual case.
        let terms = if x2 <= 1.0 / 16384.0 { &INV_ODD[..4] } else { &INV_ODD[..] };
        let series = terms.iter().rev().fold(0.0, |acc, k| k - x2 * acc);
        series * c_inv
    } else if s < 1e-300 {
        1.0
    } else {
        atan2(s, c) / s
    };
    (ax * ratio, ay * ratio)
}

/// Heading of the body x axis, rad (for the course measurement; undefined when pointing up).
#[inline]
fn heading_of(c_bn: &Matrix3<f64>) -> f64 {
    atan2(c_bn[(1, 0)], c_bn[(0, 0)])
}

const TILT_GATE: usize = 0;
const MAG_GATE: usize = 1;
const COURSE_GATE: usize = 2;
const GPS_ACCEL_GATE: usize = 3;

/// When the heading is unobserved its error is a pure gyro random walk; its variance is capped
/// at this (rad²) so that the reported sigma stays meaningful (about 180°).
const MAX_HEADING_VAR: f64 = core::f64::consts::PI * core::f64::consts::PI;

#[derive(Clone, Debug)]
pub struct ErrorStateFilter<C: EsCorrection> {
    s: EsSettings,
    aiding: Aiding,
    corr: C,
    q: Quaternion<f64>,
    c_bn: Matrix3<f64>,
    bias: Vector3<f64>,
    t: f64,
    t_mag: f64,
    t_gps: f64,
    initialised: bool,
    heading_set: bool,
    pending_mag: Option<Vector3<f64>>,
    gates: [TimeoutGate; 4],
    rest: RestDetector,
    /// Low-passed specific force in the estimated NED frame, m/s^2.
    f_n_lp: Vector3<f64>,
    /// Latest bias-corrected body rate, rad/s.
    rate: Vector3<f64>,
    accel_rejection: AccelRejection,
    mag_monitor: MagMonitor,
    flags: u32,
    /// The Euler angles of the last output, the reference for the next.
    out_reference: EulerReference,
    /// Sine and cosine of the declination.
    declination: SinCos,
}

impl<C: EsCorrection> ErrorStateFilter<C> {
    pub fn with_correction(settings: EsSettings, corr: C) -> Result<Self, &'static str> {
        settings.validate()?;
        // The accelerometer bound is applied here (with its recovery timeout), so the aiding
        // only levels and inflates the noise.
        let aiding = AidingSettings { accel_reject: f64::MAX, ..settings.aiding };
        Ok(Self {
            s: settings,
            aiding: Aiding::new(aiding),
            corr,
            q: Quaternion::identity(),
            c_bn: Matrix3::identity(),
            bias: Vector3::zeros(),
            t: 0.0,
            t_mag: f64::NAN,
            t_gps: f64::NAN,
            initialised: false,
            heading_set: false,
            pending_mag: None,
            gates: [TimeoutGate::default(); 4],
            rest: RestDetector::default(),
            f_n_lp: Vector3::zeros(),
            rate: Vector3::zeros(),
            accel_rejection: AccelRejection::default(),
            mag_monitor: MagMonitor::default(),
            flags: 0,
            out_reference: EulerReference::default(),
            declination: SinCos::of(settings.aiding.declination),
        })
    }

    pub fn settings(&self) -> &EsSettings {
        &self.s
    }

    pub fn correction(&self) -> &C {
        &self.corr
    }

    /// Body-to-NED attitude.
    pub fn quat(&self) -> &Quaternion<f64> {
        &self.q
    }

    pub fn gyro_bias(&self) -> &Vector3<f64> {
        &self.bias
    }

    pub fn covariance(&self) -> &Matrix6<f64> {
        self.corr.covariance()
    }

    fn set_quat(&mut self, q: Quaternion<f64>) {
        self.q = q * (1.0 / q.norm());
        self.c_bn = dcm_from_quat(&self.q);
    }

    /// As [`set_quat`](Self::set_quat) for a quaternion that is already unit.
    fn set_unit_quat(&mut self, q: Quaternion<f64>) {
        self.q = q;
        self.c_bn = dcm_from_quat(&self.q);
    }

    fn initialise(&mut self, t: f64, gyro: &Vector3<f64>, accel: &Vector3<f64>) {
        let (roll, pitch) = tilt_from_accel(accel);
        let s = &self.s;
        let mut ti = s.noise.init_tilt_sigma;
        // Started while moving: the levelled attitude may be off by the acceleration's tilt.
        if (accel.norm() - s.aiding.gravity).abs() > 0.5 || gyro.norm() > 0.1 {
            ti = ti.max(0.5);
        }
        let (hi, bi) = (s.noise.init_heading_sigma, s.noise.init_bias_sigma);
        let bias_var = if s.noise.gyro_bias { bi * bi } else { 0.0 };
        let p0 = Matrix6::from_diagonal(&Vector6::new(ti * ti, ti * ti, hi * hi, bias_var, bias_var, bias_var));
        self.set_quat(quat_from_euler(&Euler::new(roll, pitch, 0.0)));
        self.f_n_lp = self.c_bn * accel;
        self.corr.init(&self.s, &p0);
        self.t = t;
        self.initialised = true;
        if let Some(m) = self.pending_mag.take() {
            let m_n = self.c_bn * m;
            if has_heading(m_n[0], m_n[1], m_n.norm_squared()) {
                let nu = self.mag_heading_innovation(&m, &m_n);
                self.set_heading(nu);
            }
        }
    }

    /// Rotates the estimate about the vertical by `dpsi` (rad), the heading set outright.
    fn set_heading(&mut self, dpsi: f64) {
        self.rotate(&Vector3::new(0.0, 0.0, dpsi));
        self.corr.reset_heading(self.s.noise.init_heading_sigma * self.s.noise.init_heading_sigma);
        self.heading_set = true;
        self.corr.set_heading_observed(true);
    }

    /// Corrects the attitude by the NED rotation `phi`, and with it the NED specific-force
    /// filter, whose samples were rotated with the uncorrected attitude.
    fn rotate(&mut self, phi: &Vector3<f64>) {
        self.rotate_by(&quat_exp(phi));
    }

    /// [`rotate`](Self::rotate) by an error-state correction: the quaternion `(1, φ/2)`
    /// normalised, the Gibbs (Rodrigues) form of the small rotation, equal to `exp(φ/2)` up to
    /// `|φ|³/12` in angle (below 1e-7 rad for a correction of 0.01 rad) and free of
    /// trigonometric functions on the per-sample path.
    fn correct_attitude(&mut self, phi: &Vector3<f64>) {
        let h = phi * 0.5;
        let r = Quaternion::new(1.0, h[0], h[1], h[2]);
        self.rotate_by(&(r * (1.0 / r.norm())));
    }

    fn rotate_by(&mut self, r: &Quaternion<f64>) {
        self.set_quat(r * self.q);
        // v' = v + 2w (u × v) + 2 u × (u × v) for the unit quaternion (w, u).
        let u = Vector3::new(r.i, r.j, r.k);
        let uv = u.cross(&self.f_n_lp);
        self.f_n_lp += uv * (2.0 * r.w) + u.cross(&uv) * 2.0;
    }

    fn apply(&mut self, dx: &Vector6<f64>) {
        self.correct_attitude(&Vector3::new(dx[0], dx[1], dx[2]));
        if self.s.noise.gyro_bias {
            self.bias += Vector3::new(dx[3], dx[4], dx[5]);
        }
    }

    fn euler(&self) -> Euler {
        euler_from_dcm(&self.c_bn)
    }

    /// Heading error `φ_D` (rad) observed by the field `m` (body), `m_n = C m`: the declination
    /// minus the heading of the field in the estimated NED frame, at every attitude. With a
    /// harmonic heading correction it is the calibrated heading of [`Aiding::heading`] minus
    /// the estimate's: `Aiding::heading` compensates the tilt with the estimate's own roll and
    /// pitch, so without a correction the two are the same quantity.
    fn mag_heading_innovation(&self, m: &Vector3<f64>, m_n: &Vector3<f64>) -> f64 {
        if self.s.aiding.heading_correction == [0.0; 5] {
            // The field's heading is close to the declination whenever the estimate is good.
            let dec = self.s.aiding.declination;
            wrap_pi(dec - atan2_near(m_n[1], m_n[0], dec, self.declination))
        } else {
            let e = self.euler();
            wrap_pi(self.aiding.heading(m, e.roll, e.pitch) - e.yaw)
        }
    }

    /// Gated sequential update of the tilt states from a NED tilt error.
    fn measure_tilt(&mut self, t: f64, nu: (f64, f64), r: f64, dt: f64) -> bool {
        let p = self.corr.covariance();
        let m2 = if self.s.noise.gate_sigma > 0.0 { nu.0 * nu.0 / (p[(0, 0)] + r) + nu.1 * nu.1 / (p[(1, 1)] + r) } else { 0.0 };
        if !self.gates[TILT_GATE].pass(t, m2, self.s.noise.gate_sigma, self.s.gate_timeout) {
            return false;
        }
        let dx = self.corr.scalar(&self.s, &self.c_bn, 0, nu.0, r, dt, false);
        // The second component is measured after the first was applied: its linear innovation
        // drops by what the first moved it.
        let dx2 = self.corr.scalar(&self.s, &self.c_bn, 1, nu.1 - dx[1], r, dt, false);
        self.apply(&(dx + dx2));
        true
    }

    /// Gated heading update that leaves the tilt alone.
    fn measure_heading(&mut self, t: f64, nu: f64, r: f64, dt: f64, gate: usize) -> bool {
        let m2 = if self.s.noise.gate_sigma > 0.0 { nu * nu / (self.corr.covariance()[(HEADING, HEADING)] + r) } else { 0.0 };
        if !self.gates[gate].pass(t, m2, self.s.noise.gate_sigma, self.s.gate_timeout) {
            return false;
        }
        let dx = self.corr.scalar(&self.s, &self.c_bn, HEADING, nu, r, dt, true);
        self.apply(&dx);
        true
    }

    /// Gated vector update `nu ≈ H δx`.
    fn measure_vector(&mut self, t: f64, h: &Matrix3x6<f64>, nu: &Vector3<f64>, r: f64, dt: f64, gate: usize) -> bool {
        let sm = h * self.corr.covariance() * h.transpose() + Matrix3::identity() * r;
        let Some(s_inv) = sm.try_inverse() else { return false };
        let m2 = (nu.transpose() * s_inv * nu)[0];
        if !self.gates[gate].pass(t, m2, self.s.noise.gate_sigma, self.s.gate_timeout) {
            return false;
        }
        match self.corr.vector(&self.s, &self.c_bn, h, nu, r, dt) {
            Some(dx) => {
                self.apply(&dx);
                true
            }
            None => false,
        }
    }

    /// The GPS acceleration update: `nu = φ × f̄_n = −[f̄_n×] φ`.
    fn measure_velocity_delta(&mut self, t: f64, d: &VelocityDelta) -> bool {
        let mut h = Matrix3x6::zeros();
        h.fixed_view_mut::<3, 3>(0, 0).copy_from(&(-skew(&d.f_mean_n)));
        let sv = self.s.noise.course_noise / d.dt;
        let r = 2.0 * sv * sv + self.s.noise.accel_meas_noise * self.s.noise.accel_meas_noise;
        self.measure_vector(t, &h, &d.nu, r, d.dt, GPS_ACCEL_GATE)
    }

    /// The whole field direction against the reference: `m_ref = exp(φ) m̂_n`, so
    /// `m_ref − m̂_n = −[m̂_n×] φ` (unit vectors).
    fn measure_mag_vector(&mut self, t: f64, m: &Vector3<f64>, dip: f64, dt: f64) -> bool {
        let m_n = self.c_bn * m;
        let u = m_n / m_n.norm();
        let dec = self.s.aiding.declination;
        let reference = Vector3::new(cos(dip) * cos(dec), cos(dip) * sin(dec), sin(dip));
        let mut h = Matrix3x6::zeros();
        h.fixed_view_mut::<3, 3>(0, 0).copy_from(&(-skew(&u)));
        let r = self.s.noise.heading_noise * self.s.noise.heading_noise;
        self.measure_vector(t, &h, &(reference - u), r, dt, MAG_GATE)
    }
}

/// Interval since the previous sample of a stream (s), or `fallback` for the first one.
#[inline]
fn interval(t: f64, last: f64, fallback: f64) -> f64 {
    let d = t - last;
    if d.is_finite() && d > 0.0 {
        d
    } else {
        fallback
    }
}

impl<C: EsCorrection> Estimator for ErrorStateFilter<C> {
    fn update_imu(&mut self, t: f64, gyro: &Vector3<f64>, accel: &Vector3<f64>) {
        let dt = t - self.t;
        if self.initialised && dt > self.s.max_imu_gap {
            // The motion during the outage is unknown: start afresh as at the start, keeping
            // the gyro bias (which `initialise` leaves as it is).
            self.initialised = false;
            self.heading_set = false;
            self.corr.set_heading_observed(false);
            self.flags |= flags::IMU_GAP;
        }
        if !self.initialised {
            if self.s.aiding.can_level(accel) {
                self.initialise(t, gyro, accel);
            }
            return;
        }
        let w = gyro - self.bias;
        self.rate = w;
        if dt > 0.0 {
            self.flags |= self.corr.predict(&self.s, &self.c_bn, dt);
            self.set_unit_quat(propagate_quat(&self.q, &w, dt));
        }
        self.t = t;
        let dt_meas = if dt > 0.0 { dt } else { 0.01 };
        // The specific force in NED: levelled by the aiding while GPS is fresh (the levelled
        // direction at the magnitude of gravity: the aiding gives the direction only), the
        // sample itself otherwise (the aiding would return its direction unchanged).
        let f_n = if self.aiding.gps_fresh(t) {
            // Roll and pitch feed the aiding's along-track compensation.
            let e = self.euler();
            self.aiding.tilt(t, &w, accel, e.roll, e.pitch).map(|tilt| {
                if tilt.compensated {
                    self.flags |= flags::ACCEL_COMPENSATED;
                    self.c_bn * up_direction(tilt.roll, tilt.pitch) * self.s.aiding.gravity
                } else {
                    self.c_bn * accel
                }
            })
        } else {
            Some(self.c_bn * accel)
        };
        match f_n {
            Some(f_n) => {
                let k = dt_meas / (self.s.accel_lp_tau + dt_meas);
                self.f_n_lp += (f_n - self.f_n_lp) * k;
                let norm = self.f_n_lp.norm();
                let dev = (norm - self.s.aiding.gravity).abs();
                if norm > 0.0 && self.accel_rejection.accept(&self.s.disturbance, t, dev, self.s.aiding.accel_reject) {
                    let soft = dev / self.s.aiding.accel_soft;
                    let r = self.s.noise.tilt_noise * self.s.noise.tilt_noise * (1.0 + soft * soft);
                    if self.measure_tilt(t, tilt_error(&(self.f_n_lp * (1.0 / norm))), r, dt_meas) {
                        self.flags |= flags::ACCEL_USED;
                    } else {
                        self.flags |= flags::ACCEL_GATED;
                    }
                } else {
                    self.flags |= flags::ACCEL_REJECTED;
                }
            }
            None => self.flags |= flags::ACCEL_REJECTED,
        }
        // A GPS ground speed above `gps_min_speed` says the vehicle is not at rest, whatever the
        // gyro and accelerometer show (an aircraft in calm straight flight, a car cruising).
        if self.s.noise.gyro_bias && self.s.disturbance.rest_detection && self.aiding.latest_course(t).is_none() {
            if let Some(w_rest) = self.rest.update(&self.s.disturbance, t, dt_meas, gyro, accel) {
                let r = self.s.disturbance.rest_bias_noise * self.s.disturbance.rest_bias_noise;
                let mut total = Vector6::zeros();
                for k in 0..3 {
                    let nu = w_rest[k] - self.bias[k] - total[BIAS + k];
                    total += self.corr.scalar(&self.s, &self.c_bn, BIAS + k, nu, r, dt_meas, false);
                }
                self.apply(&total);
                self.flags |= es_flags::REST;
            }
        }
        // Samples before the first fix would be dropped at that fix: not summed at all.
        if self.s.aiding.gps_accel_update && self.aiding.has_gps() {
            self.aiding.accumulate(accel, &self.c_bn);
        }
    }

    fn update_mag(&mut self, t: f64, mag: &Vector3<f64>) {
        if !self.s.aiding.use_mag {
            return;
        }
        if !self.initialised {
            self.pending_mag = Some(*mag);
            return;
        }
        let dt = interval(t, self.t_mag, 0.01);
        self.t_mag = t;
        let m_n = self.c_bn * mag;
        if !has_heading(m_n[0], m_n[1], m_n.norm_squared()) {
            self.flags |= es_flags::MAG_DISTURBED;
            return;
        }
        let verdict = self.mag_monitor.check(&self.s.disturbance, t, &m_n, self.rate.norm());
        let nu = self.mag_heading_innovation(mag, &m_n);
        if !self.heading_set {
            self.set_heading(nu);
            return;
        }
        let (verdict_flags, skip) = verdict.flags();
        self.flags |= verdict_flags;
        if skip {
            return;
        }
        let used = match self.mag_monitor.reference_dip().filter(|_| self.s.mag_vector) {
            Some(dip) => self.measure_mag_vector(t, mag, dip, dt),
            None => self.measure_heading(t, nu, self.s.noise.heading_noise * self.s.noise.heading_noise, dt, MAG_GATE),
        };
        self.flags |= if used { flags::MAG_USED } else { flags::MAG_GATED };
    }

    fn update_gps(&mut self, t: f64, _lla: &Vector3<f64>, vel_ned: &Vector3<f64>) {
        let gm = self.aiding.on_gps(t, vel_ned, &self.c_bn.transpose());
        if !self.initialised {
            return;
        }
        let dt = interval(t, self.t_gps, 1.0);
        self.t_gps = t;
        if !self.heading_set && !self.s.aiding.use_mag {
            // Without a magnetometer the course starts the heading: exactly for a car, within the
            // crab angle for an aircraft, whose GPS acceleration updates then refine it. Waiting
            // for a course that is a heading would leave an aircraft without heading (and without
            // any GPS update) for the whole flight.
            if let Some(c) = self.aiding.latest_course(t).filter(|_| self.c_bn[(2, 0)].abs() < 0.95) {
                self.set_heading(wrap_pi(c - heading_of(&self.c_bn)));
                if !self.s.aiding.gps_course_is_heading {
                    self.corr.reset_heading(TRACK_AS_HEADING_SIGMA * TRACK_AS_HEADING_SIGMA);
                }
            }
            return;
        }
        if let Some(d) = gm.velocity_delta {
            self.flags |= if self.measure_velocity_delta(t, &d) { flags::GPS_ACCEL_USED } else { flags::GPS_ACCEL_GATED };
        }
        // The body x axis must have a heading: not when it points (nearly) straight up or down.
        if let Some(c) = gm.course.filter(|_| self.c_bn[(2, 0)].abs() < 0.95) {
            let sd = self.s.noise.course_noise / c.speed;
            let nu = wrap_pi(c.yaw - heading_of(&self.c_bn));
            self.flags |= if self.measure_heading(t, nu, sd * sd, dt, COURSE_GATE) { flags::COURSE_USED } else { flags::COURSE_GATED };
        }
    }

    fn take_output(&mut self) -> Output {
        let (q, c_bn) = if self.s.output_lead > 0.0 && self.initialised {
            let q = propagate_quat(&self.q, &self.rate, self.s.output_lead);
            (q, dcm_from_quat(&q))
        } else {
            (self.q, self.c_bn)
        };
        // Relative to the previous output's angles, which differ by one step: no atan2.
        let e = euler_from_dcm_near(&c_bn, &mut self.out_reference);
        let mut f = core::mem::take(&mut self.flags);
        if !self.initialised {
            f |= flags::NOT_INITIALISED;
        }
        if !self.heading_set {
            f |= flags::HEADING_UNINITIALISED;
        }
        Output {
            quat: [q.w, q.i, q.j, q.k],
            euler: [e.roll, e.pitch, e.yaw],
            gyro_bias: [self.bias[0], self.bias[1], self.bias[2]],
            sigma: euler_sigma(&e, &c_bn, self.corr.covariance()),
            flags: f,
        }
    }
}

/// One-sigma roll, pitch, yaw (rad) of the NED attitude error covariance (the upper 3×3 of
/// `p`) at the attitude `c_bn` (Euler angles `e`): `φ = M δe` with `M`'s columns the roll axis
/// `Rz Ry e1`, the pitch axis `Rz e2` and `e3`, whose inverse has the rows
/// `(cψ, sψ, 0)/cθ`, `(−sψ, cψ, 0)`, `tθ (cψ, sψ, 0) + e3`; the sines and cosines come from
/// `C` itself (`cθ cψ = C₀₀`, `cθ sψ = C₁₀`, `sθ = −C₂₀`). Near pitch ±90° roll and yaw are
/// undefined and reported as π, the pitch from the pitch axis alone.
pub fn euler_sigma(e: &Euler, c_bn: &Matrix3<f64>, p: &Matrix6<f64>) -> [f64; 3] {
    let quad = |a: &Vector3<f64>| {
        let v = a[0] * a[0] * p[(0, 0)] + a[1] * a[1] * p[(1, 1)] + a[2] * a[2] * p[(2, 2)]
            + 2.0 * (a[0] * a[1] * p[(0, 1)] + a[0] * a[2] * p[(0, 2)] + a[1] * a[2] * p[(1, 2)]);
        sqrt(v.max(0.0))
    };
    let ct = sqrt(c_bn[(0, 0)] * c_bn[(0, 0)] + c_bn[(1, 0)] * c_bn[(1, 0)]);
    if ct > 1e-3 {
        let sec = 1.0 / ct;
        let (cp, sp, tt) = (c_bn[(0, 0)] * sec, c_bn[(1, 0)] * sec, -c_bn[(2, 0)] * sec);
        [quad(&Vector3::new(cp * sec, sp * sec, 0.0)), quad(&Vector3::new(-sp, cp, 0.0)), quad(&Vector3::new(tt * cp, tt * sp, 1.0))]
    } else {
        let pi = core::f64::consts::PI;
        [pi, quad(&Vector3::new(-sin(e.yaw), cos(e.yaw), 0.0)), pi]
    }
}

/// The error-state Kalman filter.
pub type Eskf = ErrorStateFilter<KalmanCorrection>;

impl Eskf {
    pub fn new(settings: EsSettings) -> Result<Self, &'static str> {
        ErrorStateFilter::with_correction(settings, KalmanCorrection { p: Matrix6::zeros() })
    }
}

/// The error-state covariance and its updates.
#[derive(Clone, Debug)]
pub struct KalmanCorrection {
    p: Matrix6<f64>,
}

impl EsCorrection for KalmanCorrection {
    fn init(&mut self, _s: &EsSettings, p0: &Matrix6<f64>) {
        self.p = *p0;
    }

    fn reset_heading(&mut self, var: f64) {
        forget_heading(&mut self.p, var);
    }

    fn set_heading_observed(&mut self, _observed: bool) {}

    fn predict(&mut self, s: &EsSettings, c_bn: &Matrix3<f64>, dt: f64) -> u32 {
        // Φ = [[I, −C dt], [0, I]], Q_d = blkdiag(σ_g² dt I, σ_b² dt I), done blockwise.
        let g = -c_bn * dt;
        let paa = self.p.fixed_view::<3, 3>(0, 0).into_owned();
        let pab = self.p.fixed_view::<3, 3>(0, 3).into_owned();
        let pbb = self.p.fixed_view::<3, 3>(3, 3).into_owned();
        let top = pab + g * pbb;
        let mut new_paa = paa + g * pab.transpose() + top * g.transpose();
        new_paa = (new_paa + new_paa.transpose()) * 0.5;
        let qa = s.noise.gyro_noise * s.noise.gyro_noise * dt;
        for i in 0..3 {
            new_paa[(i, i)] += qa;
        }
        new_paa[(HEADING, HEADING)] = new_paa[(HEADING, HEADING)].min(MAX_HEADING_VAR);
        self.p.fixed_view_mut::<3, 3>(0, 0).copy_from(&new_paa);
        self.p.fixed_view_mut::<3, 3>(0, 3).copy_from(&top);
        self.p.fixed_view_mut::<3, 3>(3, 0).copy_from(&top.transpose());
        if s.noise.gyro_bias {
            let qb = s.noise.bias_walk * s.noise.bias_walk * dt;
            for i in 3..6 {
                self.p[(i, i)] += qb;
            }
        }
        0
    }

    fn covariance(&self) -> &Matrix6<f64> {
        &self.p
    }

    fn scalar(&mut self, _s: &EsSettings, c_bn: &Matrix3<f64>, i: usize, nu: f64, r: f64, _dt: f64, keep_tilt: bool) -> Vector6<f64> {
        let s = self.p[(i, i)] + r;
        let s_inv = 1.0 / s;
        let mut k: Vector6<f64> = self.p.column(i) * s_inv;
        if keep_tilt {
            // Heading only: no tilt correction, and of the bias only the component about the
            // vertical (body axes `Cᵀ e3`), the one that drives the heading; a wrong heading
            // then cannot reach the tilt through the bias either.
            k[0] = 0.0;
            k[1] = 0.0;
            let up = c_bn.row(2).transpose();
            let kb = Vector3::new(k[3], k[4], k[5]);
            k.fixed_rows_mut::<3>(BIAS).copy_from(&(up * up.dot(&kb)));
            // Joseph form, the gain being no longer the optimal one:
            // (I − K eᵢᵀ) P (I − K eᵢᵀ)ᵀ + K r Kᵀ = P − K cᵀ − c Kᵀ + S K Kᵀ (c = P eᵢ)
            // = P + K (S K − c)ᵀ − c Kᵀ, in one pass in place.
            let c: Vector6<f64> = self.p.column(i).into_owned();
            let u = k * s - c;
            for col in 0..6 {
                for row in 0..6 {
                    self.p[(row, col)] += k[row] * u[col] - c[row] * k[col];
                }
            }
        } else {
            // P − K S Kᵀ = P − c cᵀ / S (c the column i), symmetric by construction, in place.
            let c: Vector6<f64> = self.p.column(i).into_owned();
            self.p.ger(-s_inv, &c, &c, 1.0);
        }
        k * nu
    }

    fn vector(&mut self, _s: &EsSettings, _c: &Matrix3<f64>, h: &Matrix3x6<f64>, nu: &Vector3<f64>, r: f64, _dt: f64) -> Option<Vector6<f64>> {
        let pht = self.p * h.transpose();
        let sm = h * pht + Matrix3::identity() * r;
        let k = pht * sm.try_inverse()?;
        self.p -= k * sm * k.transpose();
        self.p = (self.p + self.p.transpose()) * 0.5;
        Some(k * nu)
    }
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use crate::driver::{run, Streams};
    use crate::rotation::{euler_from_quat, quat_angle_between, quat_log};
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    /// Box-Muller normal sample.
    pub fn normal<R: Rng>(rng: &mut R) -> f64 {
        let u1: f64 = rng.gen_range(f64::EPSILON..1.0);
        let u2: f64 = rng.gen();
        (-2.0 * u1.ln()).sqrt() * (2.0 * core::f64::consts::PI * u2).cos()
    }

    pub struct Run {
        pub t: Vec<f64>,
        pub imu: Vec<[f64; 6]>,
        pub mag: Vec<[f64; 3]>,
        pub truth: Vec<Quaternion<f64>>,
    }

    pub const FIELD: [f64; 3] = [20.0, 0.0, 45.0];

    /// Tumbling through every attitude (pitch through ±90° many times) at up to ~3 rad/s,
    /// with 8 s still periods ending every `rest_every` s (0: never), a gyro bias and sensor noise.
    pub fn tumbling(n: usize, dt: f64, bias: Vector3<f64>, rest_every: f64, seed: u64) -> Run {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let g = Vector3::new(0.0, 0.0, 9.80665);
        let m_n = Vector3::from(FIELD);
        let mut q = quat_from_euler(&Euler::new(0.3, -0.2, 1.0));
        let mut run = Run { t: vec![], imu: vec![], mag: vec![], truth: vec![] };
        for k in 0..n {
            let tk = k as f64 * dt;
            let still = rest_every > 0.0 && (tk % rest_every) > rest_every - 8.0;
            let w = if still {
                Vector3::zeros()
            } else {
                Vector3::new(1.5 * (0.9 * tk).sin() + 0.5, 2.0 * (0.37 * tk).cos(), 1.2 * (0.23 * tk).sin())
            };
            if k > 0 {
                q = propagate_quat(&q, &w, dt);
            }
            let cnb = dcm_from_quat(&q).transpose();
            let noise = |rng: &mut ChaCha8Rng, s: f64| Vector3::new(normal(rng) * s, normal(rng) * s, normal(rng) * s);
            let wg = w + bias + noise(&mut rng, 0.005);
            let fa = -(cnb * g) + noise(&mut rng, 0.05);
            let mm = cnb * m_n + noise(&mut rng, 0.3);
            run.t.push(tk);
            run.imu.push([wg[0], wg[1], wg[2], fa[0], fa[1], fa[2]]);
            run.mag.push([mm[0], mm[1], mm[2]]);
            run.truth.push(q);
        }
        run
    }

    pub fn rms(out: &[Output], truth: &[Quaternion<f64>], from: usize, what: fn(&Quaternion<f64>, &Quaternion<f64>) -> f64) -> f64 {
        let s: f64 = out[from..].iter().zip(&truth[from..]).map(|(o, q)| what(&crate::driver::output_quat(o), q).powi(2)).sum();
        (s / (out.len() - from) as f64).sqrt()
    }

    /// Inclination error (rad): the angle between the estimated and true vertical in body axes.
    pub fn inclination(a: &Quaternion<f64>, b: &Quaternion<f64>) -> f64 {
        let za = dcm_from_quat(a).row(2).transpose();
        let zb = dcm_from_quat(b).row(2).transpose();
        atan2(za.cross(&zb).norm(), za.dot(&zb))
    }

    pub fn run_on<E: Estimator>(est: &mut E, r: &Run, mag: bool) -> Vec<Output> {
        let mut out = vec![Output::default(); r.t.len()];
        let (tm, mg): (&[f64], &[[f64; 3]]) = if mag { (&r.t, &r.mag) } else { (&[], &[]) };
        run(est, &Streams { t_imu: &r.t, imu: &r.imu, t_mag: tm, mag: mg, t_gps: &[], gps: &[] }, &mut out);
        out
    }

    #[test]
    fn tracks_all_attitudes_and_learns_the_bias() {
        let bias = Vector3::new(0.02, -0.015, 0.01);
        let r = tumbling(60_000, 0.01, bias, 0.0, 1);
        assert!(r.truth.iter().any(|q| euler_from_quat(q).pitch.abs() > 1.45), "passes near ±90°");
        let mut f = Eskf::new(EsSettings::default()).unwrap();
        let out = run_on(&mut f, &r, true);
        let err = rms(&out, &r.truth, 20_000, quat_angle_between);
        assert!(err < 1.0f64.to_radians(), "rms {} deg", err.to_degrees());
        // The 3 s low-pass of the specific force lags the tumbling a little, which shows in the
        // bias; per-sample levelling (accel_lp_tau = 0) has none of that lag.
        let b = Vector3::from(out.last().unwrap().gyro_bias);
        assert!((b - bias).norm() < 0.004, "bias {b}");
        let out0 = run_on(&mut Eskf::new(EsSettings { accel_lp_tau: 0.0, ..Default::default() }).unwrap(), &r, true);
        let b0 = Vector3::from(out0.last().unwrap().gyro_bias);
        assert!((b0 - bias).norm() < 0.002, "bias {b0}");
        assert!(out.iter().all(|o| o.quat.iter().chain(&o.sigma).all(|v| v.is_finite())));
        // Without bias states the drift stays in the attitude.
        let mut s3 = EsSettings::default();
        s3.noise.gyro_bias = false;
        let mut f3 = Eskf::new(s3).unwrap();
        let out3 = run_on(&mut f3, &r, true);
        assert!(rms(&out3, &r.truth, 20_000, quat_angle_between) > 2.0 * err);
    }

    #[test]
    fn output_lead_compensates_latent_samples() {
        // The filter gets each inertial sample two steps late; leading the output by those two
        // steps at the current rate brings it back onto the truth.
        let dt = 0.01;
        let mut r = tumbling(30_000, dt, Vector3::new(0.01, -0.01, 0.005), 40.0, 3);
        let delay = 2;
        let late: Vec<[f64; 6]> = (0..r.imu.len()).map(|k| r.imu[k.saturating_sub(delay)]).collect();
        r.imu = late;
        let err = |lead: f64| {
            let mut f = Eskf::new(EsSettings { output_lead: lead, ..Default::default() }).unwrap();
            let out = run_on(&mut f, &r, false);
            assert!(out.iter().all(|o| o.quat.iter().chain(&o.euler).all(|v| v.is_finite())));
            (rms(&out, &r.truth, 10_000, inclination), out)
        };
        let (e0, out0) = err(0.0);
        let (e1, out1) = err(delay as f64 * dt);
        assert!(e1 < 0.5 * e0, "lead: {} deg, none: {} deg", e1.to_degrees(), e0.to_degrees());
        // The lead changes the output only, not the filter: the same bias, and the led output
        // is the plain one carried ahead by the rate the sample was integrated with (corrected by
        // the bias before this sample's measurement updates).
        for k in [10_000, 20_000, 29_999] {
            assert_eq!(out0[k].gyro_bias, out1[k].gyro_bias);
            let w = Vector3::new(r.imu[k][0], r.imu[k][1], r.imu[k][2]) - Vector3::from(out0[k - 1].gyro_bias);
            let expect = propagate_quat(&crate::driver::output_quat(&out0[k]), &w, delay as f64 * dt);
            assert!(quat_angle_between(&crate::driver::output_quat(&out1[k]), &expect) < 1e-12);
        }
        assert!(Eskf::new(EsSettings { output_lead: -0.01, ..Default::default() }).is_err());
    }

    #[test]
    fn covariance_is_consistent_with_the_error() {
        // Normalised estimation error squared of the tilt, averaged: near 2 for a consistent
        // filter (within a factor of a few for a nonlinear one with unmodelled motion).
        // The simulated noise: gyro 0.005 rad/s per 100 Hz sample (density 0.0005 rad/s/√Hz),
        // accelerometer 0.05 m/s² (0.005 rad of direction), field 0.3 µT of 49 µT (0.006 rad).
        let r = tumbling(30_000, 0.01, Vector3::new(0.01, 0.0, -0.01), 0.0, 2);
        let mut s = EsSettings::default();
        s.noise = NoiseSettings { tilt_noise: 0.005, gyro_noise: 0.0005, heading_noise: 0.006, bias_walk: 1e-6, ..s.noise };
        let mut f = Eskf::new(s).unwrap();
        let mut nees = 0.0;
        let mut n = 0.0;
        for (k, (t, row)) in r.t.iter().zip(&r.imu).enumerate() {
            f.update_imu(*t, &Vector3::new(row[0], row[1], row[2]), &Vector3::new(row[3], row[4], row[5]));
            f.update_mag(*t, &Vector3::from(r.mag[k]));
            if k > 5000 {
                let e = quat_log(&(r.truth[k] * f.quat().conjugate()));
                let p = f.covariance().fixed_view::<2, 2>(0, 0).into_owned();
                let v = nalgebra::Vector2::new(e[0], e[1]);
                nees += (v.transpose() * p.try_inverse().unwrap() * v)[0];
                n += 1.0;
            }
        }
        let nees = nees / n;
        assert!(nees > 0.5 && nees < 8.0, "mean tilt NEES {nees}");
    }
    #[test]
    fn magnetic_disturbance_never_tilts() {
        // A strong field change (a magnet) for 60 s: the tilt must be unaffected and the
        // heading kept by the gyro; afterwards the heading recovers.
        let bias = Vector3::new(0.01, 0.0, 0.0);
        let clean = tumbling(40_000, 0.01, bias, 0.0, 3);
        let mut disturbed = tumbling(40_000, 0.01, bias, 0.0, 3);
        // A magnet fixed in the room: a constant NED field added, 50 % stronger in total.
        let extra = Vector3::new(25.0, -20.0, 10.0);
        for k in 15_000..21_000 {
            let m = Vector3::from(disturbed.mag[k]) + dcm_from_quat(&clean.truth[k]).transpose() * extra;
            disturbed.mag[k] = [m[0], m[1], m[2]];
        }
        let s = EsSettings::default().with_disturbance(|d| d.mag_accept_time = 1e3);
        let out_c = run_on(&mut Eskf::new(s).unwrap(), &clean, true);
        let out_d = run_on(&mut Eskf::new(s).unwrap(), &disturbed, true);
        let incl = |o: &[Output]| rms(&o[15_000..21_000], &clean.truth[15_000..21_000], 0, inclination);
        assert!((incl(&out_d) - incl(&out_c)).abs() < 0.05f64.to_radians(), "{} vs {}", incl(&out_d), incl(&out_c));
        let worst = out_d[15_000..21_000].iter().zip(&clean.truth[15_000..21_000]).map(|(o, q)| quat_angle_between(&crate::driver::output_quat(o), q)).fold(0.0, f64::max);
        assert!(worst < 3f64.to_radians(), "worst {} deg during the disturbance", worst.to_degrees());
        let flagged = out_d[15_000..21_000].iter().filter(|o| o.flags & es_flags::MAG_DISTURBED != 0).count();
        assert!(flagged > 5_900, "{flagged} samples flagged");
        // Without the rejection the heading is pulled away.
        let mut s_off = s;
        s_off.disturbance.mag_rejection = false;
        let out_off = run_on(&mut Eskf::new(s_off).unwrap(), &disturbed, true);
        let total = |o: &[Output]| rms(&o[15_000..21_000], &clean.truth[15_000..21_000], 0, quat_angle_between);
        assert!(total(&out_off) > 3.0 * total(&out_d));
        assert!(rms(&out_d, &clean.truth, 30_000, quat_angle_between) < 1f64.to_radians());
    }

    #[test]
    fn rest_detection_learns_the_vertical_bias_without_magnetometer() {
        // 6D: the bias about the vertical is invisible to the accelerometer except through
        // rotation; rest periods measure it directly.
        let bias = Vector3::new(0.01, -0.02, 0.03);
        let r = tumbling(40_000, 0.01, bias, 30.0, 4);
        let mut f = Eskf::new(EsSettings::default()).unwrap();
        let out = run_on(&mut f, &r, false);
        let rest = out.iter().filter(|o| o.flags & es_flags::REST != 0).count();
        assert!(rest > 3000, "{rest} rest samples");
        let b = Vector3::from(out.last().unwrap().gyro_bias);
        assert!((b - bias).norm() < 0.002, "bias {b}");
        assert!(rms(&out, &r.truth, 10_000, inclination) < 0.5f64.to_radians());
        // No rest samples in the moving parts.
        let mut f2 = Eskf::new(EsSettings::default()).unwrap();
        let moving = tumbling(5_000, 0.01, bias, 0.0, 4);
        assert!(run_on(&mut f2, &moving, false).iter().all(|o| o.flags & es_flags::REST == 0));
    }

    #[test]
    fn sustained_acceleration_is_rejected_then_recovered() {
        // A level sensor pushed with 6 m/s² north for 3 s (| |f| − g | = 1.7 m/s², above the
        // bound of 1 m/s²): the tilt must not follow.
        let dt = 0.01;
        let g = 9.80665;
        let mut t = vec![];
        let mut imu = vec![];
        for k in 0..3000 {
            let a = if (1000..1300).contains(&k) { 6.0 } else { 0.0 };
            t.push(k as f64 * dt);
            imu.push([0.0, 0.0, 0.0, a, 0.0, -g]);
        }
        let s = EsSettings { accel_lp_tau: 0.0, ..Default::default() }.with_disturbance(|d| d.accel_recover_time = 10.0);
        let mut s_soft = s;
        s_soft.aiding.accel_reject = 1.0;
        let mut f = Eskf::new(s_soft).unwrap();
        let mut out = vec![Output::default(); t.len()];
        run(&mut f, &Streams { t_imu: &t, imu: &imu, t_mag: &[], mag: &[], t_gps: &[], gps: &[] }, &mut out);
        let worst = out.iter().map(|o| o.euler[1].abs()).fold(0.0, f64::max);
        assert!(worst < 1e-9, "pitch {worst}");
        assert!(out[1000..1300].iter().all(|o| o.flags & flags::ACCEL_REJECTED != 0));
        // With a recovery timeout shorter than the push, the accelerometer is used again.
        let mut s_rec = s_soft;
        s_rec.disturbance.accel_recover_time = 1.0;
        let mut f = Eskf::new(s_rec).unwrap();
        run(&mut f, &Streams { t_imu: &t, imu: &imu, t_mag: &[], mag: &[], t_gps: &[], gps: &[] }, &mut out);
        assert!(out[1110..1300].iter().all(|o| o.flags & flags::ACCEL_USED != 0));
        assert!(out[1010..1090].iter().all(|o| o.flags & flags::ACCEL_REJECTED != 0));
    }

    #[test]
    fn chunked_run_equals_single_run() {
        let r = tumbling(4000, 0.01, Vector3::new(0.01, 0.0, 0.0), 10.0, 5);
        let t_mag: Vec<f64> = r.t.iter().step_by(3).map(|x| x + 0.004).collect();
        let mag3: Vec<[f64; 3]> = r.mag.iter().step_by(3).copied().collect();
        let gps_t: Vec<f64> = (0..40).map(|k| k as f64).collect();
        let gps: Vec<[f64; 6]> = gps_t.iter().map(|_| [38.0, 46.0, 1350.0, 5.0, 1.0, 0.0]).collect();
        let st = |a: usize, b: usize, am: usize, bm: usize, ag: usize, bg: usize| Streams {
            t_imu: &r.t[a..b], imu: &r.imu[a..b], t_mag: &t_mag[am..bm], mag: &mag3[am..bm], t_gps: &gps_t[ag..bg], gps: &gps[ag..bg],
        };
        let mut whole = vec![Output::default(); r.t.len()];
        run(&mut Eskf::new(EsSettings::default()).unwrap(), &st(0, r.t.len(), 0, t_mag.len(), 0, gps.len()), &mut whole);
        let mut f = Eskf::new(EsSettings::default()).unwrap();
        let mut parts = Vec::new();
        for w in [0.0, 3.3, 17.0, 17.001, 33.0, 1e9].windows(2) {
            let sel = |ts: &[f64]| (ts.partition_point(|&x| x < w[0]), ts.partition_point(|&x| x < w[1]));
            let ((a, b), (am, bm), (ag, bg)) = (sel(&r.t), sel(&t_mag), sel(&gps_t));
            let mut out = vec![Output::default(); b - a];
            run(&mut f, &st(a, b, am, bm, ag, bg), &mut out);
            parts.extend(out);
        }
        assert_eq!(parts, whole);
    }

    #[test]
    fn tilt_error_is_the_exact_rotation() {
        let mut rng = ChaCha8Rng::seed_from_u64(6);
        for k in 0..2000 {
            // Half of them small, where the series branch is taken.
            let scale = if k % 2 == 0 { 1.5 } else { 0.03 };
            let phi = Vector3::new(rng.gen_range(-scale..scale), rng.gen_range(-scale..scale), 0.0);
            let up = Vector3::new(0.0, 0.0, -1.0);
            // u such that exp(φ) u = up.
            let u = dcm_from_quat(&quat_exp(&phi)).transpose() * up;
            let (a, b) = tilt_error(&u);
            assert!((a - phi[0]).abs() < 1e-12 * scale && (b - phi[1]).abs() < 1e-12 * scale, "{a} {b} vs {phi}");
            let (roll, pitch) = (rng.gen_range(-3.0..3.0), rng.gen_range(-1.5..1.5));
            let d = up_direction(roll, pitch);
            let (r2, p2) = tilt_from_accel(&(d * 9.8));
            assert!((wrap_pi(r2 - roll)).abs() < 1e-12 && (p2 - pitch).abs() < 1e-12);
        }
    }

    #[test]
    fn sigma_maps_the_error_covariance_to_euler_angles() {
        // Monte Carlo: sample φ ~ N(0, P), perturb, and compare the Euler spread.
        let mut rng = ChaCha8Rng::seed_from_u64(7);
        let e = Euler::new(0.4, -0.6, 2.0);
        let q = quat_from_euler(&e);
        let mut p = Matrix6::zeros();
        let a = Matrix3::new(0.01, 0.002, 0.0, 0.0, 0.008, 0.001, 0.003, 0.0, 0.02);
        p.fixed_view_mut::<3, 3>(0, 0).copy_from(&(a * a.transpose()));
        let chol = p.fixed_view::<3, 3>(0, 0).into_owned().cholesky().unwrap().l();
        let mut acc = [0.0; 3];
        let n = 20_000;
        for _ in 0..n {
            let phi = chol * Vector3::new(normal(&mut rng), normal(&mut rng), normal(&mut rng));
            let ep = euler_from_quat(&(quat_exp(&phi) * q));
            let d = [wrap_pi(ep.roll - e.roll), ep.pitch - e.pitch, wrap_pi(ep.yaw - e.yaw)];
            for k in 0..3 {
                acc[k] += d[k] * d[k];
            }
        }
        let sig = euler_sigma(&e, &dcm_from_quat(&q), &p);
        for k in 0..3 {
            let mc = (acc[k] / n as f64).sqrt();
            assert!((mc / sig[k] - 1.0).abs() < 0.03, "axis {k}: {mc} vs {}", sig[k]);
        }
    }

    #[test]
    fn mag_innovation_is_the_tilt_compensated_heading_error() {
        // The NED-angle form equals the calibrated tilt-compensated heading minus the yaw.
        let mut rng = ChaCha8Rng::seed_from_u64(8);
        let mut s = EsSettings::default();
        s.aiding.declination = 0.07;
        let mut f = Eskf::new(s).unwrap();
        for _ in 0..2000 {
            let e = Euler::new(rng.gen_range(-3.1..3.1), rng.gen_range(-1.55..1.55), rng.gen_range(-3.1..3.1));
            f.set_quat(quat_from_euler(&e));
            let m = Vector3::new(rng.gen_range(-50.0..50.0), rng.gen_range(-50.0..50.0), rng.gen_range(-50.0..50.0));
            let direct = f.mag_heading_innovation(&m, &(f.c_bn * m));
            let e = f.euler();
            let compensated = wrap_pi(f.aiding.heading(&m, e.roll, e.pitch) - e.yaw);
            assert!(wrap_pi(direct - compensated).abs() < 1e-9, "{direct} vs {compensated} at {e:?}");
        }
    }

    #[test]
    fn heading_update_is_the_joseph_form_of_its_restricted_gain() {
        let mut rng = ChaCha8Rng::seed_from_u64(9);
        let a = Matrix6::from_fn(|_, _| rng.gen_range(-1.0..1.0));
        let p0 = a * a.transpose() * 0.01 + Matrix6::identity() * 1e-4;
        let c_bn = dcm_from_quat(&quat_from_euler(&Euler::new(0.3, 0.9, -1.2)));
        let mut kc = KalmanCorrection { p: p0 };
        let (nu, r) = (0.05, 0.02);
        let dx = kc.scalar(&EsSettings::default(), &c_bn, HEADING, nu, r, 0.01, true);
        // The gain: P e₂ / S with the tilt rows removed and the bias rows projected on the
        // body vertical.
        let mut k: Vector6<f64> = p0.column(HEADING) / (p0[(HEADING, HEADING)] + r);
        k[0] = 0.0;
        k[1] = 0.0;
        let up = c_bn.row(2).transpose();
        let kb = up * up.dot(&Vector3::new(k[3], k[4], k[5]));
        k.fixed_rows_mut::<3>(BIAS).copy_from(&kb);
        let mut h = Vector6::zeros();
        h[HEADING] = 1.0;
        let ikh = Matrix6::identity() - k * h.transpose();
        let expected = ikh * p0 * ikh.transpose() + k * k.transpose() * r;
        assert!((kc.p - expected).norm() < 1e-14 * expected.norm(), "{}", (kc.p - expected).norm());
        assert!((dx - k * nu).norm() < 1e-15);
        assert!(dx[0] == 0.0 && dx[1] == 0.0);
    }

    #[test]
    fn invalid_settings_are_refused() {
        let mut s0 = EsSettings::default();
        s0.noise.tilt_noise = 0.0;
        assert!(Eskf::new(s0).is_err());
        assert!(Eskf::new(EsSettings::default().with_disturbance(|d| d.mag_norm_tol = -1.0)).is_err());
        assert!(Eskf::new(EsSettings::default().with_disturbance(|d| d.rest_time = f64::NAN)).is_err());
    }
}

