//! All-attitude error-state (multiplicative) estimators: the quaternion is the state, the filter
//! estimates its small error `φ` (a rotation vector in NED, `q_true = exp(φ/2) ⊗ q`) and the
//! gyro-bias error `δb` (body, rad/s). [`ErrorStateFilter`] is generic over how a measurement
//! corrects them: the error-state Kalman filter ([`Eskf`], covariance-based) or the error-state
//! Model Predictive Observer ([`crate::filter::error_state::esmpo::Esmpo`], Kautz/LQR gain of the same model).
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
//!   (`accel_lp_tau`, in one or two stages, `accel_lp_order`): it averages to gravity when the
//!   velocity is bounded. The filter's state is rotated with every attitude correction, so it
//!   always refers to the current estimate.
//!   The noise is inflated with the deviation of the filtered norm from `g`; beyond
//!   `accel_reject` the update is skipped until `accel_recover_time` has passed
//!   ([`crate::aiding::disturbance`]);
//! - magnetometer, heading only (default): the innovation is the heading of the field in the
//!   estimated NED frame against the calibrated reference ([`Aiding::heading`]), observing
//!   `φ_D − tan I (cos D φ_N + sin D φ_E)` ([`heading_row`]; `I` the dip, `D` the declination).
//!   The update leaves the tilt rows of the gain out, so a disturbed field can never tilt roll
//!   and pitch, while the tilt terms count in the innovation variance and the covariance; or, with `mag_vector`, the whole field direction against the learned reference
//!   (dip and declination), where the field is trusted. Samples whose norm or dip disagree with
//!   the learned field are rejected; a new field that stays consistent is accepted after
//!   `mag_accept_time`;
//! - at rest (detected from gyro and accelerometer), the low-passed gyro reading measures the
//!   bias directly;
//! - GPS: the course over ground as heading (when it is one; `φ_D + tan θ (cos ψ φ_N + sin ψ φ_E)`,
//!   updated like the magnetometer's heading) and the lag-free GPS acceleration
//!   measurement `Δv/Δt − g − mean(C f) = φ × f̄_n` ([`crate::aiding::gps::VelocityDelta`]).

pub mod eskf;
// Designs its gain online like the Euler MPO (see `filter::euler`), hence `design`.
#[cfg(feature = "design")]
pub mod esmpo;
#[cfg(feature = "alloc")]
pub mod smoother;

use crate::math::real::{Real, TINY};
use nalgebra::{Matrix3, Matrix3x6, Matrix6, Quaternion, Vector3, Vector6};

use crate::aiding::gps::{Aiding, AidingSettings, VelocityDelta};
use crate::aiding::disturbance::{AccelRejection, DisturbanceSettings, MagMonitor, RestDetector};
use crate::aiding::gate::TimeoutGate;
use crate::aiding::heading_sources::{level_into_heading, HeadingSources};
use crate::driver::{Estimator, Output};
use crate::filter::gps_update::{update_gps, GpsAided};
use crate::filter::lifecycle::{self, initial_covariance, Lifecycle};
use crate::flags;
use crate::math::fmath::{atan2, cos, fabs, sin, sqrt};
use crate::math::kinematics::propagate_quat;
use crate::model::measurement::{has_heading, tilt_from_accel};
use crate::model::noise::{per_sample_variance, NoiseSettings, SampleInterval};
use crate::math::rotation::{atan2_near, dcm_from_quat, euler_from_dcm, euler_from_dcm_near, quat_exp, quat_from_euler, skew, wrap_pi, Euler, EulerReference, SinCos};

/// Noise model and measurement handling of the error-state estimators. For the EKF these are
/// noise statistics; for the MPO the weights `Q` and `R` of its design, in the same units.
// The C interface (crates/ffi) hands this type to C as it is: hence a C layout.
#[repr(C)]
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct EsSettings {
    pub aiding: AidingSettings,
    pub disturbance: DisturbanceSettings,
    pub noise: NoiseSettings,
    /// Time constant of the low-pass filter of the specific force in NED, s (0: each sample
    /// as it is). Rotated into NED with the estimate, the specific force averages to gravity
    /// whenever the velocity stays bounded (hand-held motion, vibration), so the filtered
    /// direction measures the tilt without the acceleration that corrupts single samples.
    pub accel_lp_tau: Real,
    /// Order of that low-pass: 1, one stage of `accel_lp_tau`; 2, two stages of `accel_lp_tau / 2`
    /// each, the same delay of a slowly turning direction (`accel_lp_tau`) with the attenuation
    /// of a motion at `f` Hz falling as `f⁻²` instead of `f⁻¹` (at 1 Hz and 3 s, 0.011 instead of
    /// 0.053): hand-held motion's accelerations of a second or so are averaged out five times
    /// better at no extra lag.
    pub accel_lp_order: u32,
    /// Use the whole magnetic field direction (tilt and heading) instead of the heading alone.
    pub mag_vector: bool,
    /// A channel rejected by the gate for this long, s, is accepted again.
    pub gate_timeout: Real,
    /// The output attitude is the estimate carried ahead by this time, s, at the rate of the
    /// latest gyro sample as integrated (bias-corrected; 0: the estimate itself). It compensates a known latency of the
    /// inertial samples against the true motion (a sensor's internal low-pass, a time offset
    /// to the reference system): causal, and the filter's own state is not changed.
    pub output_lead: Real,
    /// An IMU interval longer than this, s, is an outage: the filter restarts from the next
    /// sample ([`flags::IMU_GAP`]) instead of integrating that one gyro reading over the gap.
    pub max_imu_gap: Real,
}

impl Default for EsSettings {
    fn default() -> Self {
        Self {
            aiding: AidingSettings::default(),
            disturbance: DisturbanceSettings::default(),
            // Tilt and heading: 0.08 and 0.2 rad per sample at 100 Hz.
            noise: NoiseSettings { gyro_noise: 0.005, tilt_noise: 0.008, heading_noise: 0.02, gate_sigma: 0.0, ..Default::default() },
            accel_lp_tau: 3.0,
            accel_lp_order: 1,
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
        if !(1..=2).contains(&self.accel_lp_order) {
            return Err("accel_lp_order must be 1 or 2");
        }
        crate::ranges::check_ranges(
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
pub use crate::filter::kalman::HEADING;
pub const BIAS: usize = 3;

/// How measurements correct the error state: the part in which the ESKF and the ESMPO differ.
pub trait EsCorrection {
    /// Starts from the initial covariance `p0`.
    fn init(&mut self, s: &EsSettings, p0: &Matrix6<Real>);
    /// The heading was set outright with variance `var`: forget its correlations.
    fn reset_heading(&mut self, var: Real);
    /// Time update over `dt` at the attitude `c_bn` (before the step); returns status flags.
    fn predict(&mut self, s: &EsSettings, c_bn: &Matrix3<Real>, dt: Real) -> u32;
    /// Whether the heading is observed (a magnetometer or course has been seen): the MPO's
    /// design depends on it.
    fn set_heading_observed(&mut self, observed: bool);
    /// Covariance used for gating and reported as uncertainty.
    fn covariance(&self) -> &Matrix6<Real>;
    /// Error-state increment for a direct measurement of state `i` with innovation `nu`,
    /// variance `r`, arriving every `dt_meas` s, at the attitude `c_bn`.
    #[allow(clippy::too_many_arguments)]
    fn scalar(&mut self, s: &EsSettings, c_bn: &Matrix3<Real>, i: usize, nu: Real, r: Real, dt_meas: Real) -> Vector6<Real>;
    /// Increment for a heading measurement `nu ≈ h · φ` ([`heading_row`]) with variance `r`:
    /// the tilt states `φ_N, φ_E` are left as they are (a heading source must never tilt the
    /// filter); the tilt terms of `h` enter the innovation variance.
    #[allow(clippy::too_many_arguments)]
    fn heading(&mut self, s: &EsSettings, c_bn: &Matrix3<Real>, h: &Vector3<Real>, nu: Real, r: Real, dt_meas: Real) -> Vector6<Real>;
    /// Increment for a vector measurement `nu ≈ H δx` with isotropic variance `r`; `None` if it
    /// cannot be used.
    fn vector(&mut self, s: &EsSettings, c_bn: &Matrix3<Real>, h: &Matrix3x6<Real>, nu: &Vector3<Real>, r: Real, dt_meas: Real) -> Option<Vector6<Real>>;
    /// The correction of a new filter of the same settings ([`ErrorStateFilter::reset`]).
    fn fresh(&self) -> Self
    where
        Self: Sized;
    /// Whether `other` was made with the same settings of its own (the MPO's design), beyond
    /// the [`EsSettings`] the filter compares.
    fn same_settings(&self, other: &Self) -> bool;
}

/// The unit specific-force direction (body) whose roll and pitch (by [`tilt_from_accel`]) are
/// `roll`, `pitch`: the exact inverse, so a levelled tilt from [`Aiding::tilt`] gives back the
/// levelled direction.
#[inline]
fn up_direction(roll: Real, pitch: Real) -> Vector3<Real> {
    let (sf, cf, st, ct) = (sin(roll), cos(roll), sin(pitch), cos(pitch));
    Vector3::new(st, -sf * ct, -cf * ct)
}

/// The tilt error `(φ_N, φ_E)` (rad) that rotates the direction `u` (unit, NED) onto straight up
/// `(0, 0, −1)`, exactly: `|φ|` is the angle between them.
#[inline]
fn tilt_error(u: &Vector3<Real>) -> (Real, Real) {
    // u × (0, 0, −1) = (−u_E, u_N, 0): horizontal, so the error has no heading part.
    let (ax, ay) = (-u[1], u[0]);
    let s = sqrt(ax * ax + ay * ay);
    let c = -u[2];
    // angle / s, by the series of atan(x)/x in x = s/c where it converges fast (errors below
    // 2°, x² < 1.3e-3: eight terms leave a remainder below 1e-23), atan2 beyond.
    const INV_ODD: [Real; 8] = [1.0, 1.0 / 3.0, 1.0 / 5.0, 1.0 / 7.0, 1.0 / 9.0, 1.0 / 11.0, 1.0 / 13.0, 1.0 / 15.0];
    let ratio = if c > 0.0 && s < 0.035 * c {
        let c_inv = 1.0 / c;
        let x = s * c_inv;
        let x2 = x * x;
        // Four terms suffice below x = 1/128 (remainder below 2e-17), the usual case.
        let terms = if x2 <= 1.0 / 16384.0 { &INV_ODD[..4] } else { &INV_ODD[..] };
        let series = terms.iter().rev().fold(0.0, |acc, k| k - x2 * acc);
        series * c_inv
    } else if s < TINY {
        1.0
    } else {
        atan2(s, c) / s
    };
    (ax * ratio, ay * ratio)
}

/// The row `h` of a heading measurement `ν ≈ h · φ`: the change in the heading of the NED
/// vector `v` when the attitude is corrected by `φ` (`v → v + φ × v`),
/// `h = (−v_D v_N, −v_D v_E, v_N² + v_E²) / (v_N² + v_E²)`. For the magnetometer `v` is the
/// field in the estimated frame (`h = (−tan I cos D, −tan I sin D, 1)`, `I` the dip, `D` the
/// declination), for the course the body x axis (`h = (tan θ cos ψ, tan θ sin ψ, 1)`): a tilt
/// error shows in the heading multiplied by the tangent of the vector's elevation.
#[inline]
pub(crate) fn heading_row(v: &Vector3<Real>) -> Vector3<Real> {
    let k = -v[2] / (v[0] * v[0] + v[1] * v[1]);
    Vector3::new(k * v[0], k * v[1], 1.0)
}

/// Heading of the body x axis, rad (for the course measurement; undefined when pointing up).
#[inline]
fn heading_of(c_bn: &Matrix3<Real>) -> Real {
    atan2(c_bn[(1, 0)], c_bn[(0, 0)])
}

const TILT_GATE: usize = 0;
const MAG_GATE: usize = 1;
const COURSE_GATE: usize = 2;
const GPS_ACCEL_GATE: usize = 3;

/// When the heading is unobserved its error is a pure gyro random walk; its variance is capped
/// at this (rad²) so that the reported sigma stays meaningful (about 180°).
const MAX_HEADING_VAR: Real = crate::math::real::consts::PI * crate::math::real::consts::PI;

#[derive(Clone, Copy, Debug)]
pub struct ErrorStateFilter<C: EsCorrection> {
    s: EsSettings,
    aiding: Aiding,
    corr: C,
    q: Quaternion<Real>,
    c_bn: Matrix3<Real>,
    bias: Vector3<Real>,
    t: Real,
    /// Typical intervals of the IMU, magnetometer and GPS streams, each its own.
    imu_interval: SampleInterval,
    mag_interval: SampleInterval,
    gps_interval: SampleInterval,
    life: Lifecycle,
    gates: [TimeoutGate; 4],
    rest: RestDetector,
    /// Low-passed specific force in the estimated NED frame, m/s^2.
    f_n_lp: Vector3<Real>,
    /// The first stage of that low-pass when it has two (`accel_lp_order`), m/s^2.
    f_n_lp1: Vector3<Real>,
    /// Latest bias-corrected body rate, rad/s.
    rate: Vector3<Real>,
    accel_rejection: AccelRejection,
    mag_monitor: MagMonitor,
    /// The magnetometer judged against the course, and its online calibration.
    sources: HeadingSources,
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
        let aiding = AidingSettings { accel_reject: Real::MAX, ..settings.aiding };
        Ok(Self {
            s: settings,
            aiding: Aiding::new(aiding),
            corr,
            q: Quaternion::identity(),
            c_bn: Matrix3::identity(),
            bias: Vector3::zeros(),
            t: 0.0,
            imu_interval: SampleInterval::new(0.01),
            mag_interval: SampleInterval::new(0.01),
            gps_interval: SampleInterval::new(1.0),
            life: Lifecycle::default(),
            gates: [TimeoutGate::default(); 4],
            rest: RestDetector::default(),
            f_n_lp: Vector3::zeros(),
            f_n_lp1: Vector3::zeros(),
            rate: Vector3::zeros(),
            accel_rejection: AccelRejection::default(),
            mag_monitor: MagMonitor::default(),
            sources: HeadingSources::new(settings.aiding.heading_sources, settings.aiding.heading_correction, settings.aiding.declination),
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

    /// The verdict on the magnetometer and its online calibration.
    pub fn heading_sources(&self) -> &HeadingSources {
        &self.sources
    }

    /// Body-to-NED attitude.
    pub fn quat(&self) -> &Quaternion<Real> {
        &self.q
    }

    pub fn gyro_bias(&self) -> &Vector3<Real> {
        &self.bias
    }

    pub fn covariance(&self) -> &Matrix6<Real> {
        self.corr.covariance()
    }

    fn set_quat(&mut self, q: Quaternion<Real>) {
        self.q = q * (1.0 / q.norm());
        self.c_bn = dcm_from_quat(&self.q);
    }

    /// As [`set_quat`](Self::set_quat) for a quaternion that is already unit.
    fn set_unit_quat(&mut self, q: Quaternion<Real>) {
        self.q = q;
        self.c_bn = dcm_from_quat(&self.q);
    }

    fn initialise(&mut self, t: Real, gyro: &Vector3<Real>, accel: &Vector3<Real>) {
        let (roll, pitch) = tilt_from_accel(accel);
        let p0 = initial_covariance(&self.s.noise, self.s.aiding.gravity, gyro, accel);
        self.set_quat(quat_from_euler(&Euler::new(roll, pitch, 0.0)));
        self.f_n_lp = self.c_bn * accel;
        self.f_n_lp1 = self.f_n_lp;
        self.corr.init(&self.s, &p0);
        self.t = t;
        self.life.initialised = true;
        if let Some(m) = self.life.pending_mag.take().filter(|_| self.sources.mag_usable()) {
            let m = self.sources.corrected(&m);
            let m_n = self.c_bn * m;
            if has_heading(m_n[0], m_n[1], m_n.norm_squared()) {
                let nu = self.mag_heading_innovation(&m, &m_n);
                self.set_heading(nu);
            }
        }
    }

    /// Rotates the estimate about the vertical by `dpsi` (rad), the heading set outright.
    fn set_heading(&mut self, dpsi: Real) {
        self.rotate(&Vector3::new(0.0, 0.0, dpsi));
        self.corr.reset_heading(self.s.noise.init_heading_sigma * self.s.noise.init_heading_sigma);
        self.life.heading_set = true;
        self.corr.set_heading_observed(true);
    }

    /// Corrects the attitude by the NED rotation `phi`, and with it the NED specific-force
    /// filter, whose samples were rotated with the uncorrected attitude.
    fn rotate(&mut self, phi: &Vector3<Real>) {
        self.rotate_by(&quat_exp(phi));
    }

    /// [`rotate`](Self::rotate) by an error-state correction: the quaternion `(1, φ/2)`
    /// normalised, the Gibbs (Rodrigues) form of the small rotation, equal to `exp(φ/2)` up to
    /// `|φ|³/12` in angle (below 1e-7 rad for a correction of 0.01 rad) and free of
    /// trigonometric functions on the per-sample path.
    fn correct_attitude(&mut self, phi: &Vector3<Real>) {
        let h = phi * 0.5;
        let r = Quaternion::new(1.0, h[0], h[1], h[2]);
        self.rotate_by(&(r * (1.0 / r.norm())));
    }

    fn rotate_by(&mut self, r: &Quaternion<Real>) {
        self.set_quat(r * self.q);
        // v' = v + 2w (u × v) + 2 u × (u × v) for the unit quaternion (w, u).
        let u = Vector3::new(r.i, r.j, r.k);
        let turn = |v: &mut Vector3<Real>| {
            let uv = u.cross(v);
            *v += uv * (2.0 * r.w) + u.cross(&uv) * 2.0;
        };
        turn(&mut self.f_n_lp);
        if self.s.accel_lp_order == 2 {
            turn(&mut self.f_n_lp1);
        }
    }

    fn apply(&mut self, dx: &Vector6<Real>) {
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
    fn mag_heading_innovation(&self, m: &Vector3<Real>, m_n: &Vector3<Real>) -> Real {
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
    fn measure_tilt(&mut self, t: Real, nu: (Real, Real), r: Real, dt: Real) -> bool {
        let p = self.corr.covariance();
        let m2 = if self.s.noise.gate_sigma > 0.0 { nu.0 * nu.0 / (p[(0, 0)] + r) + nu.1 * nu.1 / (p[(1, 1)] + r) } else { 0.0 };
        if !self.gates[TILT_GATE].pass(t, m2, self.s.noise.gate_sigma, self.s.gate_timeout) {
            return false;
        }
        let dx = self.corr.scalar(&self.s, &self.c_bn, 0, nu.0, r, dt);
        // The second component is measured after the first was applied: its linear innovation
        // drops by what the first moved it.
        let dx2 = self.corr.scalar(&self.s, &self.c_bn, 1, nu.1 - dx[1], r, dt);
        self.apply(&(dx + dx2));
        true
    }

    /// Gated heading update `nu ≈ h · φ` that leaves the tilt alone.
    #[allow(clippy::too_many_arguments)]
    fn measure_heading(&mut self, t: Real, nu: Real, h: &Vector3<Real>, r: Real, dt: Real, gate: usize) -> bool {
        let m2 = if self.s.noise.gate_sigma > 0.0 {
            let paa = self.corr.covariance().fixed_view::<3, 3>(0, 0).into_owned();
            nu * nu / ((h.transpose() * paa * h)[0] + r)
        } else {
            0.0
        };
        if !self.gates[gate].pass(t, m2, self.s.noise.gate_sigma, self.s.gate_timeout) {
            return false;
        }
        let dx = self.corr.heading(&self.s, &self.c_bn, h, nu, r, dt);
        self.apply(&dx);
        true
    }

    /// Gated vector update `nu ≈ H δx`.
    fn measure_vector(&mut self, t: Real, h: &Matrix3x6<Real>, nu: &Vector3<Real>, r: Real, dt: Real, gate: usize) -> bool {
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
    fn velocity_delta_update(&mut self, t: Real, d: &VelocityDelta) -> bool {
        let mut h = Matrix3x6::zeros();
        h.fixed_view_mut::<3, 3>(0, 0).copy_from(&(-skew(&d.f_mean_n)));
        if d.vertical_weight != 1.0 {
            h.row_mut(2).scale_mut(d.vertical_weight);
        }
        let r = d.variance(self.s.noise.course_noise, self.s.noise.accel_meas_noise);
        self.measure_vector(t, &h, &d.nu, r, d.dt, GPS_ACCEL_GATE)
    }

    /// The whole field direction against the reference: `m_ref = exp(φ) m̂_n`, so
    /// `m_ref − m̂_n = −[m̂_n×] φ` (unit vectors).
    fn measure_mag_vector(&mut self, t: Real, m: &Vector3<Real>, dip: Real, dt: Real) -> bool {
        let m_n = self.c_bn * m;
        let u = m_n / m_n.norm();
        let dec = self.s.aiding.declination;
        let reference = Vector3::new(cos(dip) * cos(dec), cos(dip) * sin(dec), sin(dip));
        let mut h = Matrix3x6::zeros();
        h.fixed_view_mut::<3, 3>(0, 0).copy_from(&(-skew(&u)));
        let r = per_sample_variance(self.sources.mag_heading_noise(self.s.noise.heading_noise), dt);
        self.measure_vector(t, &h, &(reference - u), r, dt, MAG_GATE)
    }
}

/// The calls that steer a running filter: reset, set the heading, take and restore the state.
impl<C: EsCorrection + Clone> ErrorStateFilter<C> {
    lifecycle::steering_calls!();

    /// Sets the heading (yaw, rad, NED) outright by a rotation about the vertical, which keeps
    /// the tilt and the gyro bias, with the uncertainty `init_heading_sigma` (its correlations
    /// dropped); a magnetometer or course sample no longer starts the heading, it corrects it.
    /// Refused before the start.
    pub fn set_yaw(&mut self, yaw: Real) -> Result<(), &'static str> {
        lifecycle::check_yaw(yaw, &self.life)?;
        self.set_heading(wrap_pi(yaw - self.euler().yaw));
        Ok(())
    }
}

impl<C: EsCorrection> GpsAided for ErrorStateFilter<C> {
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
        self.c_bn
    }
    fn heading(&mut self) -> Real {
        heading_of(&self.c_bn)
    }
    fn gps_interval(&mut self, t: Real) -> Real {
        self.gps_interval.tick(t)
    }
    fn set_heading_to(&mut self, yaw: Real) {
        self.set_heading(wrap_pi(yaw - heading_of(&self.c_bn)));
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
        // The course measures the heading of the body x axis.
        let h = heading_row(&self.c_bn.column(0).into_owned());
        self.measure_heading(t, nu, &h, r, dt, COURSE_GATE)
    }
    fn course_noise(&self) -> Real {
        self.s.noise.course_noise
    }
    fn accel_meas_noise(&self) -> Real {
        self.s.noise.accel_meas_noise
    }
}

impl<C: EsCorrection> Estimator for ErrorStateFilter<C> {
    fn update_imu(&mut self, t: Real, gyro: &Vector3<Real>, accel: &Vector3<Real>) {
        let dt = t - self.t;
        // The typical interval converts the noise densities; the time filters take the actual one.
        let dt_meas = self.imu_interval.tick(t);
        let dt_lp = if dt > 0.0 { dt } else { dt_meas };
        if self.life.restart_after_gap(dt, self.s.max_imu_gap) {
            // `initialise` leaves the gyro bias as it is.
            self.corr.set_heading_observed(false);
            self.flags |= flags::IMU_GAP;
        }
        if !self.life.initialised {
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
                if self.s.accel_lp_order == 2 {
                    let k = dt_lp / (0.5 * self.s.accel_lp_tau + dt_lp);
                    self.f_n_lp1 += (f_n - self.f_n_lp1) * k;
                    self.f_n_lp += (self.f_n_lp1 - self.f_n_lp) * k;
                } else {
                    let k = dt_lp / (self.s.accel_lp_tau + dt_lp);
                    self.f_n_lp += (f_n - self.f_n_lp) * k;
                }
                let norm = self.f_n_lp.norm();
                let dev = fabs(norm - self.s.aiding.gravity);
                if norm > 0.0 && self.accel_rejection.accept(&self.s.disturbance, t, dev, self.s.aiding.accel_reject) {
                    let soft = dev / self.s.aiding.accel_soft;
                    let r = per_sample_variance(self.s.noise.tilt_noise, dt_meas) * (1.0 + soft * soft);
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
            if let Some(w_rest) = self.rest.update(&self.s.disturbance, t, dt_lp, gyro, accel) {
                let r = per_sample_variance(self.s.disturbance.rest_bias_noise, dt_meas);
                let mut total = Vector6::zeros();
                for k in 0..3 {
                    let nu = w_rest[k] - self.bias[k] - total[BIAS + k];
                    total += self.corr.scalar(&self.s, &self.c_bn, BIAS + k, nu, r, dt_meas);
                }
                self.apply(&total);
                self.flags |= flags::REST;
            }
        }
        // Samples before the first fix would be dropped at that fix: not summed at all.
        if self.aiding.wants_record() {
            self.aiding.record(t, accel, &self.c_bn, &w, dt);
        }
    }

    fn update_mag(&mut self, t: Real, mag: &Vector3<Real>) {
        if !self.s.aiding.use_mag {
            return;
        }
        if self.life.hold_mag(mag) {
            return;
        }
        let dt = self.mag_interval.tick(t);
        let (mag, published) = self.sources.correct_mag(t, mag, &self.c_bn.row(2).transpose(), &self.rate, &mut self.mag_monitor, &mut self.life.heading_set);
        let mag = &mag;
        let m_n = self.c_bn * mag;
        if !has_heading(m_n[0], m_n[1], m_n.norm_squared()) {
            self.flags |= flags::MAG_DISTURBED;
            return;
        }
        // The field levelled into the heading frame (forward, right) is what the course judges
        // and the online calibration's heading reads: levelled only where one of them needs it.
        let (x_n, x_e) = (self.c_bn[(0, 0)], self.c_bn[(1, 0)]);
        self.sources.on_mag_ned(t, m_n[0], m_n[1], x_n, x_e);
        if !self.sources.mag_usable() {
            self.flags |= flags::MAG_INCONSISTENT;
            return;
        }
        let verdict = self.mag_monitor.check(&self.s.disturbance, t, &m_n, self.rate.norm());
        let learned = self.sources.learned_in_use().then(|| level_into_heading(m_n[0], m_n[1], x_n, x_e)).and_then(
            |(hx, hy, yaw)| self.sources.learned_heading(hx, hy).map(|learned| wrap_pi(learned - yaw)),
        );
        let nu = match learned {
            Some(nu) => nu,
            None => self.mag_heading_innovation(mag, &m_n),
        };
        if !self.life.heading_set || published {
            // A first heading, or the first from a field without its hard iron: set outright.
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
            None => {
                let r = per_sample_variance(self.sources.mag_heading_noise(self.s.noise.heading_noise), dt);
                self.measure_heading(t, nu, &heading_row(&m_n), r, dt, MAG_GATE)
            }
        };
        self.flags |= if used { flags::MAG_USED } else { flags::MAG_GATED };
    }

    fn update_gps(&mut self, t: Real, lla: &Vector3<Real>, vel_ned: &Vector3<Real>) {
        update_gps(self, t, lla, vel_ned);
    }

    fn take_output(&mut self) -> Output {
        let mut f = core::mem::take(&mut self.flags);
        if !self.life.initialised {
            f |= flags::NOT_INITIALISED;
        }
        if !self.life.heading_set {
            f |= flags::HEADING_UNINITIALISED;
        }
        let lead = if self.life.initialised { self.s.output_lead } else { 0.0 };
        output_row(&self.q, &self.c_bn, &self.rate, lead, &self.bias, self.corr.covariance(), &mut self.out_reference, f)
    }
}

/// The output row of the attitude `q` (`c_bn` its matrix), carried ahead by `lead` s at the
/// rate `rate`, with the gyro bias `bias`, the error covariance `p` and the flags `f`; the Euler
/// angles are taken relative to `reference`, the previous row's.
#[allow(clippy::too_many_arguments)]
fn output_row(q: &Quaternion<Real>, c_bn: &Matrix3<Real>, rate: &Vector3<Real>, lead: Real, bias: &Vector3<Real>, p: &Matrix6<Real>, reference: &mut EulerReference, f: u32) -> Output {
    let (q, c_bn) = if lead > 0.0 {
        let q = propagate_quat(q, rate, lead);
        (q, dcm_from_quat(&q))
    } else {
        (*q, *c_bn)
    };
    // Relative to the previous output's angles, which differ by one step: no atan2.
    let e = euler_from_dcm_near(&c_bn, reference);
    Output {
        quat: [q.w, q.i, q.j, q.k],
        euler: [e.roll, e.pitch, e.yaw],
        gyro_bias: [bias[0], bias[1], bias[2]],
        sigma: euler_sigma(&e, &c_bn, p),
        flags: f,
    }
}

/// One-sigma roll, pitch, yaw (rad) of the NED attitude error covariance (the upper 3×3 of
/// `p`) at the attitude `c_bn` (Euler angles `e`): `φ = M δe` with `M`'s columns the roll axis
/// `Rz Ry e1`, the pitch axis `Rz e2` and `e3`, whose inverse has the rows
/// `(cψ, sψ, 0)/cθ`, `(−sψ, cψ, 0)`, `tθ (cψ, sψ, 0) + e3`; the sines and cosines come from
/// `C` itself (`cθ cψ = C₀₀`, `cθ sψ = C₁₀`, `sθ = −C₂₀`). Near pitch ±90° roll and yaw are
/// undefined and reported as π, the pitch from the pitch axis alone.
pub fn euler_sigma(e: &Euler, c_bn: &Matrix3<Real>, p: &Matrix6<Real>) -> [Real; 3] {
    let quad = |a: &Vector3<Real>| {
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
        let pi = crate::math::real::consts::PI;
        [pi, quad(&Vector3::new(-sin(e.yaw), cos(e.yaw), 0.0)), pi]
    }
}
