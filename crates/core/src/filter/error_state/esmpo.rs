//! The Model Predictive Observer on the error-state model ([`crate::filter::error_state`]), built on the
//! generic MPO correction over a linearised model `(F, G, H)` ([`crate::observer::design::ModelMpo`]:
//! the gain design under a recomputation policy and the exact sampled-data correction).
//!
//! The error-state model, in the coordinates `(φ, z = C δb)` (NED attitude error and the
//! bias error rotated to NED at the linearisation point), is
//! `φ̇ = −z − n_g`, `ż = 0 (+ n_b)`, `y = (φ_N, φ_E[, φ_D])`: the same at every attitude (`C`
//! only maps `z` back to the body bias, `δb = Cᵀ z`), so the gain is exact at any attitude and
//! never meets the Euler form's singularity at pitch ±90°. It is designed on the observed axes
//! only: tilt alone until a heading source has been seen (6D), tilt and heading after. At rest
//! the gyro measures the bias directly through a third design (`F = 0`, `H = I`).

use crate::math::real::Real;
use nalgebra::{Matrix3, Matrix3x6, Matrix6, Vector2, Vector3, Vector6};

use crate::flags;
use crate::math::fmath::powi;
use crate::filter::error_state::{EsCorrection, EsSettings, ErrorStateFilter, BIAS, HEADING};
use crate::filter::kalman::forget_heading;
use crate::observer::mpc::{MpcDesign, PoleChoice};
use crate::observer::design::{validate_design, GainPolicy, GainStats, ModelMpo};

// The C interface (crates/ffi) hands this type to C as it is: hence a C layout.
#[repr(C)]
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct EsmpoSettings {
    pub filter: EsSettings,
    /// Prediction horizon `T_p`, s.
    pub horizon: Real,
    /// Kautz functions per dual input `N`.
    pub terms: usize,
    /// Exponential data weighting `α`, 1/s.
    pub alpha: Real,
    /// When the gain is recomputed, as the settings `gain_policy` and `gain_param`: "every-step"
    /// (every IMU sample, as in the paper), "periodic" (every `gain_param` s) or "on-change" (when
    /// the linearisation, a measurement interval or the measurements' information has changed by
    /// more than the relative tolerance `gain_param`).
    pub policy: GainPolicy,
    /// Multiplier of the process weight `Q` in the design (moves the LQR poles inside the
    /// horizon when the noise-based weights give slower ones).
    pub q_scale: Real,
    /// Time constant with which the bias follows the gyro at rest, s: the rest design's process
    /// weight is its measurement weight over `rest_tau²`, so its gain is `1/rest_tau`. (The
    /// noise-based weight, a bias walk of 1e-5 rad/s/√s, would give minutes, where a Kalman
    /// filter converges quickly from its initial covariance; the MPO has no such transient.)
    pub rest_tau: Real,
}

impl Default for EsmpoSettings {
    fn default() -> Self {
        Self {
            filter: EsSettings::default(),
            horizon: 20.0,
            terms: 4,
            alpha: 0.0,
            policy: GainPolicy::OnChange(0.05),
            q_scale: 1.0,
            rest_tau: 2.0,
        }
    }
}

impl EsmpoSettings {
    pub fn validate(&self) -> Result<(), &'static str> {
        self.filter.validate()?;
        crate::ranges::check_ranges(&[(self.rest_tau, "rest_tau must be positive (s)")], &[])?;
        validate_design(self.horizon, self.terms, self.alpha, self.q_scale, self.policy)
    }
}

/// The error-state MPO.
pub type Esmpo = ErrorStateFilter<EsmpoCorrection>;

impl Esmpo {
    pub fn new(settings: EsmpoSettings) -> Result<Self, &'static str> {
        settings.validate()?;
        ErrorStateFilter::with_correction(settings.filter, EsmpoCorrection::new(&settings))
    }
}

/// Time without an accelerometer tilt measurement (s) after which the vector measurements'
/// tilt weight is the design's.
const TIME_WITHOUT_TILT: Real = 2.0;

/// A vector measurement's axis whose information `|h_i|²` is below this fraction of its mean
/// over the axes (`1 − u_i²` for `−[u×]`: within 13° of the unobserved direction) is not used.
const MIN_AXIS_INFORMATION: Real = 0.05;

/// Which design a channel belongs to.
const TILT: usize = 0;
const FULL: usize = 1;
const REST: usize = 2;

/// The ESMPO's three designs and the covariance they imply.
#[derive(Clone, Debug)]
pub struct EsmpoCorrection {
    q_scale: Real,
    rest_tau: Real,
    bias: bool,
    /// Tilt only (6D), tilt and heading (9D), bias at rest.
    models: [ModelMpo; 3],
    heading_observed: bool,
    /// Continuous-time weight of each measurement kind in the design now in force.
    design_weight: [Real; 3],
    /// Time since the last accelerometer tilt measurement, s; when there are none (an aircraft
    /// while GPS is fresh) the GPS acceleration's tilt pseudo-measurements set the tilt weight of
    /// the design instead (`gps_tilt_weight`).
    time_without_tilt: Real,
    gps_tilt_weight: Real,
    /// Covariance in body coordinates for gating and output.
    p: Matrix6<Real>,
    /// Variance of the unobserved heading (6D): a gyro random walk.
    heading_var: Real,
    c_bn: Matrix3<Real>,
    /// The settings it was made with, for a reset and to tell a state of other settings.
    settings: EsmpoSettings,
}

/// The error-state model on the observed axes `axes` (0 north, 1 east, 2 down), with bias states
/// when `bias`: states `φ_axes` then `z_axes`.
fn build_error_state_model(m: &mut ModelMpo, na: usize, bias: bool, s: &EsSettings, q_scale: Real, weights: &[Real]) {
    m.f.fill(0.0);
    m.g.fill(0.0);
    m.qc.fill(0.0);
    m.h.fill(0.0);
    m.r.fill(0.0);
    for k in 0..na {
        m.g[(k, k)] = -1.0;
        m.qc[(k, k)] = s.noise.gyro_noise * s.noise.gyro_noise * q_scale;
        m.h[(k, k)] = 1.0;
        m.r[(k, k)] = weights[k];
        if bias {
            m.f[(k, na + k)] = -1.0;
            m.g[(na + k, na + k)] = 1.0;
            // A floor keeps the dual problem well posed even with a tiny bias walk.
            m.qc[(na + k, na + k)] = (s.noise.bias_walk * s.noise.bias_walk).max(1e-14) * q_scale;
        }
    }
}

impl EsmpoCorrection {
    fn new(s: &EsmpoSettings) -> Self {
        let design = MpcDesign { horizon: s.horizon, terms: s.terms, alpha: s.alpha, poles: PoleChoice::Lqr };
        let bias = s.filter.noise.gyro_bias;
        let nb = if bias { 2 } else { 1 };
        let models = [
            ModelMpo::new(2 * nb, 2 * nb, 2, design.clone(), s.policy),
            ModelMpo::new(3 * nb, 3 * nb, 3, design.clone(), s.policy),
            ModelMpo::new(3, 3, 3, design, s.policy),
        ];
        Self {
            settings: *s,
            q_scale: s.q_scale,
            rest_tau: s.rest_tau,
            bias,
            models,
            heading_observed: false,
            design_weight: [0.0; 3],
            time_without_tilt: Real::INFINITY,
            gps_tilt_weight: 0.0,
            p: Matrix6::zeros(),
            heading_var: 0.0,
            c_bn: Matrix3::identity(),
        }
    }

    /// Gain computations and failures of all designs.
    pub fn stats(&self) -> GainStats {
        self.models.iter().fold(GainStats::default(), |a, m| {
            let s = m.stats();
            GainStats { computed: a.computed + s.computed, failed: a.failed + s.failed }
        })
    }

    /// The design in force for the attitude channels.
    fn active(&self) -> usize {
        if self.heading_observed {
            FULL
        } else {
            TILT
        }
    }

    /// Sets the weights of the designs (the squared noise densities: continuous-time weights, the
    /// same at every rate) and refreshes the gains.
    fn refresh(&mut self, s: &EsSettings, dt: Real) -> u32 {
        let mut w = [s.noise.tilt_noise * s.noise.tilt_noise, s.noise.heading_noise * s.noise.heading_noise, s.disturbance.rest_bias_noise * s.disturbance.rest_bias_noise];
        if self.time_without_tilt > TIME_WITHOUT_TILT && self.gps_tilt_weight > 0.0 {
            w[0] = self.gps_tilt_weight;
        }
        let mut fl = 0;
        let active = self.active();
        let na = if active == FULL { 3 } else { 2 };
        build_error_state_model(&mut self.models[active], na, self.bias, s, self.q_scale, &[w[0], w[0], w[1]]);
        match self.models[active].refresh(dt) {
            Ok(true) => {
                self.design_weight[0] = w[0];
                self.design_weight[1] = w[1];
            }
            Ok(false) => {}
            Err(_) => fl |= flags::GAIN_FAILED,
        }
        if self.bias && s.disturbance.rest_detection {
            build_error_state_model(&mut self.models[REST], 3, false, s, self.q_scale, &[w[2]; 3]);
            // The rest design: the bias alone (F = 0, H = I), gain 1/rest_tau.
            let qb = w[2] / (self.rest_tau * self.rest_tau);
            for k in 0..3 {
                self.models[REST].g[(k, k)] = 1.0;
                self.models[REST].qc[(k, k)] = qb;
            }
            match self.models[REST].refresh(dt) {
                Ok(true) => self.design_weight[2] = w[2],
                Ok(false) => {}
                Err(_) => fl |= flags::GAIN_FAILED,
            }
        }
        fl
    }

    /// The body-coordinate covariance from the active design (`δb = Cᵀ z`).
    fn update_covariance(&mut self, s: &EsSettings, dt: Real) {
        let active = self.active();
        let m = &self.models[active];
        if !m.has_gain() {
            return;
        }
        let na = if active == FULL { 3 } else { 2 };
        let pd = m.covariance();
        // Design coordinates (φ_axes, z_axes) into 6-vectors (φ, z).
        let mut pz = Matrix6::zeros();
        let idx = |k: usize| if k < na { k } else { 3 + (k - na) };
        for a in 0..pd.nrows() {
            for b in 0..pd.ncols() {
                pz[(idx(a), idx(b))] = pd[(a, b)];
            }
        }
        if na == 2 {
            self.heading_var = (self.heading_var + s.noise.gyro_noise * s.noise.gyro_noise * dt).min(powi(crate::math::real::consts::PI, 2));
            pz[(HEADING, HEADING)] = self.heading_var;
            pz[(5, 5)] = s.noise.init_bias_sigma * s.noise.init_bias_sigma;
        }
        // T = blkdiag(I, Cᵀ) maps (φ, z) to (φ, δb).
        let mut t = Matrix6::identity();
        t.fixed_view_mut::<3, 3>(3, 3).copy_from(&self.c_bn.transpose());
        self.p = t * pz * t.transpose();
    }

    /// Increment of an attitude channel `i` (0..3) of the active design.
    fn attitude_increment(&self, i: usize, nu: Real, r: Real, dt: Real, keep_tilt: bool) -> Vector6<Real> {
        let active = self.active();
        let na = if active == FULL { 3 } else { 2 };
        let mut dx = Vector6::zeros();
        if i >= na {
            return dx;
        }
        let m = &self.models[active];
        let kind = if i == HEADING { 1 } else { 0 };
        let scale = self.design_weight[kind] / (r * dt);
        let mut inc = [0.0; 6];
        let n = m.gain().nrows();
        m.increment(i, i, nu, scale, dt, &mut inc[..n]);
        let mut dz = Vector3::zeros();
        for k in 0..na {
            dx[k] = inc[k];
            if self.bias {
                dz[k] = inc[na + k];
            }
        }
        if keep_tilt {
            dx[0] = 0.0;
            dx[1] = 0.0;
        }
        let db = self.c_bn.transpose() * dz;
        dx.fixed_rows_mut::<3>(BIAS).copy_from(&db);
        dx
    }
}

impl EsCorrection for EsmpoCorrection {
    fn fresh(&self) -> Self {
        Self::new(&self.settings)
    }

    fn same_settings(&self, other: &Self) -> bool {
        self.settings == other.settings
    }

    fn init(&mut self, s: &EsSettings, p0: &Matrix6<Real>) {
        self.p = *p0;
        self.heading_var = s.noise.init_heading_sigma * s.noise.init_heading_sigma;
        for m in &mut self.models {
            m.reset();
        }
    }

    fn reset_heading(&mut self, var: Real) {
        forget_heading(&mut self.p, var);
        self.heading_var = var;
    }

    fn set_heading_observed(&mut self, observed: bool) {
        self.heading_observed = observed;
    }

    fn predict(&mut self, s: &EsSettings, c_bn: &Matrix3<Real>, dt: Real) -> u32 {
        self.c_bn = *c_bn;
        self.time_without_tilt += dt;
        let fl = self.refresh(s, dt);
        self.update_covariance(s, dt);
        fl
    }

    fn covariance(&self) -> &Matrix6<Real> {
        &self.p
    }

    fn scalar(&mut self, _s: &EsSettings, _c: &Matrix3<Real>, i: usize, nu: Real, r: Real, dt: Real) -> Vector6<Real> {
        if i < BIAS {
            if i != HEADING {
                self.time_without_tilt = 0.0;
            }
            return self.attitude_increment(i, nu, r, dt, false);
        }
        let j = i - BIAS;
        let mut inc = [0.0; 3];
        self.models[REST].increment(j, j, nu, self.design_weight[2] / (r * dt), dt, &mut inc);
        let mut dx = Vector6::zeros();
        // The rest design is diagonal: channel j moves bias j only.
        dx[i] = inc[j];
        dx
    }

    fn heading(&mut self, _s: &EsSettings, _c: &Matrix3<Real>, h: &Vector3<Real>, nu: Real, r: Real, dt: Real) -> Vector6<Real> {
        // The heading channel never corrects the tilt, so the tilt error it sees (`h_t · φ_t`)
        // is noise to it: its variance is added to the measurement's.
        let ht = Vector2::new(h[0], h[1]);
        let leak = (ht.transpose() * self.p.fixed_view::<2, 2>(0, 0) * ht)[0];
        self.attitude_increment(HEADING, nu, r + leak, dt, true)
    }

    fn vector(&mut self, _s: &EsSettings, _c: &Matrix3<Real>, h: &Matrix3x6<Real>, nu: &Vector3<Real>, r: Real, dt: Real) -> Option<Vector6<Real>> {
        // The MPO's measurements are direct attitude-error observations: take the vector one
        // axis at a time, each by least squares on its own column with the innovation the
        // previous axes left, at its own variance `r / |h_i|²`. `ν = −[f×] φ` never observes φ
        // along `f`: an axis close to that direction (`|h_i|² = |f|² (1 − u_i²)` small) is
        // skipped. (A joint, regularised solve of the three axes gave the tilt axes the huge
        // variance of that direction whenever `f` was not exactly vertical, so that in flight,
        // where the GPS acceleration alone carries the tilt, the tilt gain collapsed.)
        let ha = h.fixed_view::<3, 3>(0, 0).into_owned();
        let scale = 0.5 * ha.norm_squared();
        if !(scale > 0.0) {
            return None;
        }
        let mut rest = *nu;
        let mut dx = Vector6::zeros();
        let mut tilt_var = [Real::INFINITY; 2];
        for i in 0..3 {
            if i == HEADING && !self.heading_observed {
                continue;
            }
            let col = ha.column(i);
            let hh = col.norm_squared();
            if hh < MIN_AXIS_INFORMATION * scale {
                continue;
            }
            if i < HEADING {
                tilt_var[i] = r / hh;
            }
            let inc = self.attitude_increment(i, col.dot(&rest) / hh, r / hh, dt, false);
            rest -= ha * inc.fixed_rows::<3>(0);
            dx += inc;
        }
        if self.time_without_tilt > TIME_WITHOUT_TILT && tilt_var.iter().all(|v| v.is_finite()) {
            self.gps_tilt_weight = 0.5 * (tilt_var[0] + tilt_var[1]) * dt;
        }
        Some(dx)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::filter::error_state::eskf::tests::{inclination, rms, run_on, tumbling};
    use crate::linalg;
    use crate::math::rotation::quat_angle_between;

    /// Duality on the error-state model: as the horizon grows (in slowest closed-loop time
    /// constants) the MPO gain converges to the steady-state Kalman-Bucy gain `P Hᵀ R⁻¹` of the
    /// same weights, computed independently from the filter Riccati equation.
    #[test]
    fn gain_converges_to_kalman_bucy() {
        let s = EsSettings::default();
        for (na, bias) in [(3, true), (2, true), (3, false)] {
            let n = if bias { 2 * na } else { na };
            let mut worst = vec![];
            let weights = [s.noise.tilt_noise.powi(2), s.noise.tilt_noise.powi(2), s.noise.heading_noise.powi(2)];
            let mut probe = ModelMpo::new(n, n, na, MpcDesign::new(1.0, n), GainPolicy::EveryStep);
            build_error_state_model(&mut probe, na, bias, &s, 1.0, &weights);
            probe.refresh(0.0).unwrap();
            let q = &probe.g * &probe.qc * probe.g.transpose();
            let kb = linalg::care(&probe.f.transpose(), &probe.h.transpose(), &q, &probe.r).unwrap();
            let l_kb = &kb.p * probe.h.transpose() * probe.r.clone().try_inverse().unwrap();
            let slowest = 1.0 / kb.eig_re.iter().map(|v| v.abs()).fold(Real::INFINITY, Real::min);
            for tc in [1.0, 3.0, 10.0, 30.0] {
                let mut m = ModelMpo::new(n, n, na, MpcDesign::new(tc * slowest, n), GainPolicy::EveryStep);
                build_error_state_model(&mut m, na, bias, &s, 1.0, &weights);
                m.refresh(0.0).unwrap();
                worst.push((m.gain() - &l_kb).norm() / l_kb.norm());
                // The covariance it reports is the same Riccati solution.
                assert!((m.covariance() - &kb.p).norm() < 1e-9 * kb.p.norm());
            }
            eprintln!("na={na} bias={bias}: relative |L_mpo − L_kb| at 1, 3, 10, 30 time constants {:?}", worst.iter().map(|w| format!("{w:.1e}")).collect::<Vec<_>>());
            assert!(worst.windows(2).all(|w| w[1] < w[0]), "{worst:?}");
            assert!(worst[3] < 1e-6, "{worst:?}");
        }
    }

    #[test]
    fn heading_channel_never_moves_the_tilt() {
        let s = EsmpoSettings::default();
        let mut c = EsmpoCorrection::new(&s);
        c.init(&s.filter, &Matrix6::identity());
        c.set_heading_observed(true);
        let rot = crate::math::rotation::dcm_from_euler(&crate::math::rotation::Euler::new(0.4, 1.2, -2.0));
        c.predict(&s.filter, &rot, 0.0035);
        let dx = c.heading(&s.filter, &rot, &Vector3::new(-2.0, 0.5, 1.0), 0.1, 0.04, 0.0035);
        assert!(dx[0].abs() < 1e-15 && dx[1].abs() < 1e-15 && dx[2] > 0.0, "{dx}");
        // The bias correction of the heading channel is along the vertical in body axes.
        let db = Vector3::new(dx[3], dx[4], dx[5]);
        let up_b = rot.transpose() * Vector3::z();
        assert!(db.cross(&up_b).norm() < 1e-12 * db.norm().max(1e-300), "{db} vs {up_b}");
    }

    #[test]
    fn tracks_all_attitudes_with_finite_regular_gains() {
        let bias = Vector3::new(0.02, -0.015, 0.01);
        // Tumbling with an 8 s pause every 40 s, where the bias is measured directly.
        let r = tumbling(60_000, 0.01, bias, 40.0, 1);
        for policy in [GainPolicy::OnChange(0.05), GainPolicy::EveryStep] {
            let mut f = Esmpo::new(EsmpoSettings { policy, ..Default::default() }).unwrap();
            let out = run_on(&mut f, &r, true);
            let err = rms(&out, &r.truth, 20_000, quat_angle_between);
            eprintln!("{policy:?}: rms {:.3} deg, {:?}", err.to_degrees(), f.correction().stats());
            assert!(err < (1.5 as Real).to_radians(), "{policy:?}: rms {} deg", err.to_degrees());
            let st = f.correction().stats();
            assert_eq!(st.failed, 0);
            assert!(out.iter().all(|o| o.flags & flags::GAIN_FAILED == 0 && o.quat.iter().all(|v| v.is_finite())));
            if policy == GainPolicy::EveryStep {
                assert!(st.computed >= 2 * 59_999, "{st:?}");
            }
            let b = Vector3::from(out.last().unwrap().gyro_bias);
            assert!((b - bias).norm() < 0.004, "{policy:?}: bias {b}");
        }
        // 6D: inclination only.
        let mut f = Esmpo::new(EsmpoSettings::default()).unwrap();
        let out = run_on(&mut f, &tumbling(30_000, 0.01, bias, 20.0, 2), false);
        assert!(out.iter().all(|o| o.flags & flags::HEADING_UNINITIALISED != 0));
        let r6 = tumbling(30_000, 0.01, bias, 20.0, 2);
        assert!(rms(&out, &r6.truth, 10_000, inclination) < (0.5 as Real).to_radians());
    }
}
