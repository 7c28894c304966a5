//! The paper's Model Predictive Observer (docs/theory.md) on the Euler-angle state: the
//! [`EulerFilter`] with a gain from the continuous-time MPC of the dual system, the input
//! expanded in Kautz functions placed at the LQR poles ([`crate::observer::mpc`]).
//!
//! Gain: at the linearisation `F = [[J, −E], [0, 0]]` (`J` the Jacobian of the Euler rates,
//! `E` the rate matrix; only the angle block without bias states), five measurement channels:
//! roll, pitch and heading observed directly (`H` rows `e_i`) and the GPS acceleration
//! `ν = φ × f̄ = −[f̄×] M δe` (the full linearisation the EKF uses: it observes the tilt, and the
//! heading whenever the vehicle accelerates horizontally, e.g. an aircraft in a turn) in the two
//! directions it observes, orthogonal to `f̄` (the third, along `f̄`, is never observed:
//! [`gps_plane`]), `Q = blkdiag(σ_g² E Eᵀ, σ_b² I)` and the continuous-time measurement weights
//! `R = diag(N_t², N_t², N_h², r_a Δ_a I₂)` (`N` the tilt and heading noise densities, `r_a` the
//! GPS acceleration's variance per fix and `Δ_a` the fix interval), `L = K_mpc(Fᵀ, Hᵀ, Q, R)ᵀ`:
//! the same gain at every sample rate. Only the measurement kinds actually arriving count: a
//! kind not seen for 2 s (and three of its intervals) leaves the design (a direct channel keeps
//! a weight 10⁶ times larger, so that the dual problem stays solvable; the GPS rows become
//! zero). Otherwise, e.g. on an aircraft whose accelerometer levelling stops while GPS aids, the
//! design counts on a tilt measurement that never comes and the GPS gain stays weak.
//!
//! Sampled data (docs/theory.md): a measurement of state `i` with innovation `ν` held over its
//! interval `Δ` drives `ẋ = L_i (y − x_i)`, whose exact solution is `x += L_i ν (1 − e^{−ℓΔ})/ℓ`
//! with `ℓ = L_ii`: the correction never overshoots (`x_i` moves by at most `ν`), for any
//! sampling interval, unlike a raw `Δ L ν`; the GPS acceleration, a vector, by the matrix form
//! of the same solution ([`ModelMpo::vector_gain`]). Measurements whose variance differs from the
//! design's (inflated accelerometer noise, the GPS course) scale `L_i` by the ratio of the
//! continuous-time weights.
//!
//! The covariance used for gating and reported as uncertainty is the error covariance of this
//! observer with the gains it actually applies: propagated with the noise model like the EKF's
//! and Joseph-updated at each correction. It grows while nothing is measured, where the design's
//! steady-state Riccati solution does not: with that one, after an unaided stretch (an aircraft
//! on the ground with GPS but no heading yet) every GPS acceleration was gated out.
//!
//! The gain design under the recomputation policy and the sampled-data correction are those of
//! the generic [`ModelMpo`], shared with the error-state MPO ([`crate::filter::error_state::esmpo`]).

use crate::math::real::Real;
use nalgebra::{Matrix2x6, Matrix3x6, Matrix6, Matrix6x2, Matrix6x3, RowVector3, Vector2, Vector3, Vector6};
#[cfg(test)]
use nalgebra::Matrix3;

use crate::flags;
use crate::filter::euler::{Correction, EulerFilter, FilterSettings};
use crate::filter::kalman::forget_heading;
use crate::filter::euler::ekf::propagate_covariance;
use crate::math::fmath::{cos, sin};
use crate::math::kinematics::linearisation;
use crate::observer::design::{validate_design, GainPolicy, GainStats, ModelMpo};
use crate::observer::mpc::MpcDesign;
use crate::math::rotation::Euler;

// The C interface (crates/ffi) hands this type to C as it is: hence a C layout.
#[repr(C)]
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct MpoSettings {
    pub filter: FilterSettings,
    /// Prediction horizon `T_p`, s.
    pub horizon: Real,
    /// Kautz functions per dual input `N`.
    pub terms: usize,
    /// Exponential data weighting `α`, 1/s. The AHRS's closed-loop time constants (seconds for
    /// the angles, a minute for the biases) are far longer than a horizon of a few seconds,
    /// where the plain receding-horizon gain is up to hundreds of times weaker than the LQR gain
    /// and leaves the biases unobserved; weighting shifts every mode by `α`, so that `α T_p ≥ 5`
    /// puts the horizon beyond five weighted time constants while keeping the LQR limit.
    pub alpha: Real,
    /// When the gain is recomputed, as the settings `gain_policy` and `gain_param`: "every-step"
    /// (every IMU sample, as in the paper), "periodic" (every `gain_param` s) or "on-change" (when
    /// the linearisation, a measurement interval or the measurements' information has changed by
    /// more than the relative tolerance `gain_param`).
    pub policy: GainPolicy,
    /// Multiplier of the process weight `Q` (the noise-based `FilterSettings`) in the design:
    /// the MPO's tuning knob between smoothing (small) and tracking (large).
    pub q_scale: Real,
}

impl Default for MpoSettings {
    fn default() -> Self {
        Self {
            filter: FilterSettings::default(),
            horizon: 2.0,
            terms: 5,
            alpha: 2.5,
            policy: GainPolicy::OnChange(0.05),
            q_scale: 10.0,
        }
    }
}

impl MpoSettings {
    pub fn validate(&self) -> Result<(), &'static str> {
        self.filter.validate()?;
        validate_design(self.horizon, self.terms, self.alpha, self.q_scale, self.policy)
    }
}

/// The MPO.
pub type Mpo = EulerFilter<MpoCorrection>;

impl Mpo {
    pub fn new(settings: MpoSettings) -> Result<Self, &'static str> {
        settings.validate()?;
        EulerFilter::with_correction(settings.filter, MpoCorrection::new(&settings))
    }
}

const GPS_ROWS: core::ops::Range<usize> = 3..5;
const CHANNELS: usize = 5;
/// Measurement kinds, each with its weight and presence: tilt (channels 0, 1), heading (2), GPS
/// acceleration (3, 4).
const TILT_KIND: usize = 0;
const HEADING_KIND: usize = 1;
const GPS_KIND: usize = 2;
/// A kind not measured for this long (s), and for at least three of its intervals, is absent
/// from the design: its information must not be counted on (an aircraft's accelerometer tilt
/// while GPS aids, a heading without magnetometer), or the other channels' gains stay weak.
/// Samples withheld by a disturbance test or the gate count as measured
/// ([`Correction::withheld`]): a hand-held sensor's accelerometer, rejected through seconds of
/// fast motion, must not take the tilt out of the design, whose heading channel would then
/// correct roll and pitch through the kinematics (BROAD trial 16 diverged so, 144°).
const ABSENT_AFTER: Real = 2.0;
/// An absent direct channel stays in the design with its weight times this: no information to
/// speak of, but every state stays detectable, so the dual problem keeps its solution.
const ABSENT_WEIGHT: Real = 1e6;

#[derive(Clone, Debug)]
pub struct MpoCorrection {
    /// The linearisation `(F, G = I, H, Q, R)` over the five channels and its gain.
    model: ModelMpo,
    q_scale: Real,
    /// States in the design: 6 with bias states, 3 without.
    n: usize,
    /// Continuous-time weight per channel of each kind in the gain in force: rad² s (tilt,
    /// heading), (m/s²)² s (GPS acceleration).
    design_weight: [Real; 3],
    /// Interval (s) of each kind as last measured, and the time since (s).
    seen_dt: [Real; 3],
    since: [Real; 3],
    /// The GPS acceleration's `H` (Euler coordinates) in its observable plane ([`gps_plane`])
    /// and its variance (m²/s⁴) at the last epoch.
    gps_h: Matrix2x6<Real>,
    /// The heading (rad) at the last time update: it orients the GPS plane's axes.
    yaw: Real,
    gps_r: Real,
    /// The direct channels' gain (6×3; rows of absent bias states are zero).
    l: Matrix6x3<Real>,
    /// The error covariance of this observer with its actual gains (module docs).
    p: Matrix6<Real>,
    /// The settings it was made with, for a reset and to tell a state of other settings.
    settings: MpoSettings,
}

impl MpoCorrection {
    fn new(s: &MpoSettings) -> Self {
        let n = if s.filter.noise.gyro_bias { 6 } else { 3 };
        let design = MpcDesign { horizon: s.horizon, terms: s.terms, alpha: s.alpha, poles: crate::observer::mpc::PoleChoice::Lqr };
        let mut model = ModelMpo::new(n, n, CHANNELS, design, s.policy);
        for i in 0..3 {
            model.h[(i, i)] = 1.0;
        }
        for i in 0..n {
            model.g[(i, i)] = 1.0;
        }
        Self {
            settings: *s,
            model,
            q_scale: s.q_scale,
            n,
            design_weight: [0.0; 3],
            seen_dt: [0.01, 0.01, 1.0],
            since: [Real::INFINITY; 3],
            gps_h: Matrix2x6::zeros(),
            yaw: 0.0,
            gps_r: 1.0,
            l: Matrix6x3::zeros(),
            p: Matrix6::zeros(),
        }
    }

    pub fn stats(&self) -> GainStats {
        self.model.stats()
    }

    /// The current gain of the direct channels `L` (6×3; rows of absent bias states are zero).
    pub fn gain(&self) -> &Matrix6x3<Real> {
        &self.l
    }

    /// A direct measurement of state `i` arrived, every `dt` s: its kind is present.
    fn measured(&mut self, i: usize, dt: Real) {
        let k = if i == 2 { HEADING_KIND } else { TILT_KIND };
        self.seen_dt[k] = dt;
        self.since[k] = 0.0;
    }

    fn present(&self, kind: usize) -> bool {
        self.since[kind] <= ABSENT_AFTER.max(3.0 * self.seen_dt[kind])
    }

    /// Continuous-time weight per channel of each kind: the squared densities of the tilt and
    /// heading, the same at every rate; the GPS acceleration's per-fix variance times its interval.
    fn weights(&self, s: &FilterSettings) -> [Real; 3] {
        [s.noise.tilt_noise * s.noise.tilt_noise, s.noise.heading_noise * s.noise.heading_noise, self.gps_r * self.seen_dt[GPS_KIND]]
    }

    /// Sets `F`, `Q` (as `Q_c` with `G = I`) of the model at the attitude `e` with the body rate
    /// `w`, and `H`, `R` of the channels present.
    fn linearise(&mut self, s: &FilterSettings, e: &Euler, w: &Vector3<Real>) {
        self.yaw = e.yaw;
        let (em, j, _) = linearisation(e, w);
        let qa = em * em.transpose() * (s.noise.gyro_noise * s.noise.gyro_noise * self.q_scale);
        let m = &mut self.model;
        for r in 0..3 {
            for c in 0..3 {
                m.f[(r, c)] = j[(r, c)];
                m.qc[(r, c)] = qa[(r, c)];
                if self.n == 6 {
                    m.f[(r, c + 3)] = -em[(r, c)];
                }
            }
        }
        if self.n == 6 {
            // The bias walk keeps the dual problem well posed even when it is tiny.
            let qb = (s.noise.bias_walk * s.noise.bias_walk).max(1e-14) * self.q_scale;
            for i in 3..6 {
                m.qc[(i, i)] = qb;
            }
        }
        self.set_channels(s);
    }

    fn set_channels(&mut self, s: &FilterSettings) {
        let w = self.weights(s);
        let inflate = |present: bool| if present { 1.0 } else { ABSENT_WEIGHT };
        let (tilt, heading, gps) = (self.present(TILT_KIND), self.present(HEADING_KIND), self.present(GPS_KIND));
        let m = &mut self.model;
        m.r[(0, 0)] = w[TILT_KIND] * inflate(tilt);
        m.r[(1, 1)] = w[TILT_KIND] * inflate(tilt);
        m.r[(2, 2)] = w[HEADING_KIND] * inflate(heading);
        for (k, row) in GPS_ROWS.enumerate() {
            m.r[(row, row)] = if gps { w[GPS_KIND] } else { 1.0 };
            for c in 0..self.n {
                // An absent GPS acceleration carries no information at all (zero rows).
                m.h[(row, c)] = if gps { self.gps_h[(k, c)] } else { 0.0 };
            }
        }
    }

    /// Refreshes the gain by the policy; `false` if a computation failed.
    fn refresh(&mut self, s: &FilterSettings, dt: Real) -> bool {
        let result = self.model.refresh(dt);
        if matches!(result, Ok(true)) {
            self.design_weight = self.weights(s);
            let l = self.model.gain();
            self.l.fill(0.0);
            for r in 0..self.n {
                for c in 0..3 {
                    self.l[(r, c)] = l[(r, c)];
                }
            }
        }
        result.is_ok()
    }

    /// The exact sampled-data increment of one direct measurement of state `i` (module docs)
    /// with innovation `nu`, variance `r`, interval `dt` (s).
    fn correct(&self, i: usize, nu: Real, r: Real, dt: Real) -> Vector6<Real> {
        let k = if i == 2 { HEADING_KIND } else { TILT_KIND };
        // Continuous-time weight of the design over that of this measurement.
        let scale = self.design_weight[k] / (r * dt);
        let mut inc = [0.0; 6];
        self.model.increment(i, i, nu, scale, dt, &mut inc[..self.n]);
        Vector6::from(inc)
    }

    /// Joseph update of the error covariance for the correction `δx += K (y − H δx)` with the
    /// measurement noise `r I`: valid for any gain, so `P` stays the covariance of this
    /// observer's error, growing while nothing is measured (for gating and output).
    fn joseph<const M: usize>(&mut self, k: &nalgebra::SMatrix<Real, 6, M>, h: &nalgebra::SMatrix<Real, M, 6>, r: Real) {
        let a = Matrix6::identity() - k * h;
        let p = a * self.p * a.transpose() + k * k.transpose() * r;
        self.p = (p + p.transpose()) * 0.5;
    }
}

/// The rows (2×3, orthonormal) projecting a GPS-acceleration residual `ν = −[f̄×] M δe` (NED)
/// onto the plane it lives in, orthogonal to the mean specific force `f̄`: along `f̄` nothing is
/// observed (`f̄ᵀ H = 0`), that component of the residual is noise only, and a third design
/// channel for it only costs. `f̄`'s direction is `H`'s left null vector, the longest cross
/// product of two columns of its angle block (each column is `⊥ f̄`). The first axis is the
/// heading `yaw` (rad) projected onto the plane, the second completes it: in these axes `H`
/// depends on `f̄` relative to the vehicle's heading, not on the heading itself, as the design
/// does not (`F` is independent of yaw), so the on-change policy sees a change of `H` only when
/// the vehicle's acceleration changes, not while it turns. `None` without a plane (`f̄ ≈ 0`).
fn gps_plane(h: &Matrix3x6<Real>, yaw: Real) -> Option<nalgebra::Matrix2x3<Real>> {
    let c = [0, 1, 2].map(|i| h.fixed_view::<3, 1>(0, i).into_owned());
    let u = [c[0].cross(&c[1]), c[0].cross(&c[2]), c[1].cross(&c[2])]
        .into_iter()
        .max_by(|a, b| a.norm_squared().total_cmp(&b.norm_squared()))?;
    let scale = h.norm_squared();
    if !(u.norm_squared() > 1e-12 * scale * scale) {
        return None;
    }
    // One sign for `f̄`'s direction, so the axes do not flip between epochs.
    let u = if u[2] < 0.0 { -u.normalize() } else { u.normalize() };
    let along = |a: Vector3<Real>| a - u * u.dot(&a);
    let mut a1 = along(Vector3::new(cos(yaw), sin(yaw), 0.0));
    if a1.norm_squared() < 1e-6 {
        // `f̄` along the heading (never with gravity about): the lateral axis instead.
        a1 = along(Vector3::new(-sin(yaw), cos(yaw), 0.0));
    }
    let a1 = a1.normalize();
    let a2 = u.cross(&a1);
    Some(nalgebra::Matrix2x3::from_rows(&[RowVector3::from(a1.transpose()), RowVector3::from(a2.transpose())]))
}

impl Correction for MpoCorrection {
    fn fresh(&self) -> Self {
        Self::new(&self.settings)
    }

    fn same_settings(&self, other: &Self) -> bool {
        self.settings == other.settings
    }

    fn init(&mut self, _s: &FilterSettings, p0: &Matrix6<Real>) {
        self.p = *p0;
        self.since = [Real::INFINITY; 3];
        self.model.reset();
    }

    fn reset_heading(&mut self, var: Real) {
        forget_heading(&mut self.p, var);
    }

    fn predict(&mut self, s: &FilterSettings, e: &Euler, w: &Vector3<Real>, dt: Real) -> u32 {
        for t in &mut self.since {
            *t += dt;
        }
        self.linearise(s, e, w);
        let mut f = 0;
        if !self.refresh(s, dt) {
            // The previous gain stays in force: a failed design never produces NaN.
            f |= flags::GAIN_FAILED;
        }
        propagate_covariance(&mut self.p, s, e, w, dt);
        f
    }

    fn covariance(&self) -> &Matrix6<Real> {
        &self.p
    }

    fn withheld(&mut self, i: usize, dt: Real) {
        // Measured, if not used: the kind stays in the design (not absent).
        self.measured(i, dt);
    }

    fn scalar(&mut self, _s: &FilterSettings, i: usize, nu: Real, r: Real, dt: Real) -> Vector6<Real> {
        self.measured(i, dt);
        let g = self.correct(i, 1.0, r, dt);
        let mut h = nalgebra::RowVector6::zeros();
        h[i] = 1.0;
        self.joseph(&g, &h, r);
        g * nu
    }

    fn vector(&mut self, s: &FilterSettings, h: &Matrix3x6<Real>, nu: &Vector3<Real>, r: Real, dt: Real) -> Option<Vector6<Real>> {
        // The GPS acceleration observes tilt, and heading whenever the vehicle accelerates
        // horizontally, through its full linearisation `H = −[f̄×] M`, in the two directions
        // it can see: its own channels of the design, refreshed (by the policy) for this
        // epoch's `H`.
        let b = gps_plane(h, self.yaw)?;
        self.seen_dt[GPS_KIND] = dt;
        self.since[GPS_KIND] = 0.0;
        self.gps_h = b * h;
        self.gps_r = r;
        self.set_channels(s);
        self.refresh(s, 0.0);
        let scale = self.design_weight[GPS_KIND] / (r * dt);
        let kd = self.model.vector_gain(GPS_ROWS, scale, dt)?;
        let mut k = Matrix6x2::zeros();
        for row in 0..self.n {
            for c in 0..2 {
                k[(row, c)] = kd[(row, c)];
            }
        }
        let hp = self.gps_h;
        self.joseph(&k, &hp, r);
        let nu2: Vector2<Real> = b * nu;
        Some(k * nu2)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    impl MpoCorrection {
        /// Designs a gain now, whatever the policy says.
        fn design_now(&mut self, s: &FilterSettings) -> bool {
            self.model.reset();
            self.refresh(s, 0.0)
        }
    }

    /// Duality on the AHRS linearisation: with a horizon of 10 slowest closed-loop time
    /// constants the MPO gain equals the steady-state Kalman-Bucy gain `P Hᵀ R⁻¹`.
    #[test]
    fn long_horizon_gain_is_kalman_bucy() {
        for (e, w) in [
            (Euler::new(0.0, 0.0, 0.0), Vector3::zeros()),
            (Euler::new(0.3, -0.2, 1.0), Vector3::new(0.1, -0.05, 0.3)),
        ] {
            let base = MpoSettings { q_scale: 100.0, terms: 6, ..Default::default() };
            let mut c = MpoCorrection::new(&base);
            c.since = [0.0, 0.0, Real::INFINITY];
            c.linearise(&base.filter, &e, &w);
            assert!(c.design_now(&base.filter));
            let lqr = c.model.workspace().dual().lqr().unwrap();
            let slowest = lqr.eig_re.iter().map(|v| v.abs()).fold(Real::INFINITY, Real::min);
            let s = MpoSettings { horizon: 10.0 / slowest, ..base };
            let mut c = MpoCorrection::new(&s);
            c.since = [0.0, 0.0, Real::INFINITY];
            c.linearise(&s.filter, &e, &w);
            assert!(c.design_now(&s.filter), "failed at horizon {} s", s.horizon);
            let lqr = c.model.workspace().dual().lqr().unwrap();
            let kb = &lqr.p * c.model.h.transpose() * c.model.r.clone().try_inverse().unwrap();
            let diff = (c.model.gain() - &kb).norm() / kb.norm();
            assert!(diff < 1e-3, "relative difference {diff:e} at horizon {} s", s.horizon);
        }
    }

    /// docs/theory.md: the sampled observer's error dynamics over one measurement period,
    /// `C^j Φ^k` (k IMU steps of `Φ = e^{F dt}`, j corrections `C = Π_i (I − g_i e_iᵀ)` with the
    /// exact sampled gains), have spectral radius below 1 for IMU rates 50-1000 Hz and
    /// measurement rates 1-1000 Hz, at linearisations along a turning, climbing trajectory.
    #[test]
    fn sampled_error_dynamics_are_stable() {
        use crate::linalg::expm;
        let mut worst: Real = 0.0;
        for &imu_hz in &[50.0, 100.0, 200.0, 1000.0] {
            for &meas_hz in &[1.0, 10.0, 100.0, 1000.0] {
                let dt = 1.0 / imu_hz;
                let dm = 1.0 / meas_hz;
                for k in 0..6 {
                    let t = k as Real * 7.0;
                    let e = Euler::new(0.5 * (0.3 * t).sin(), 0.25 * (0.2 * t).cos(), 0.4 * t);
                    let w = Vector3::new(0.3 * (0.7 * t).cos(), 0.1 * (0.5 * t).sin(), 0.4);
                    let s = MpoSettings::default();
                    let mut c = MpoCorrection::new(&s);
                    c.seen_dt = [dm, dm, 1.0];
                    c.since = [0.0, 0.0, Real::INFINITY];
                    c.linearise(&s.filter, &e, &w);
                    assert!(c.design_now(&s.filter));
                    let f = expm(&(&c.model.f * dt)).unwrap();
                    let phi = Matrix6::from_fn(|r, q| f[(r, q)]);
                    let mut corr = Matrix6::<Real>::identity();
                    for i in 0..3 {
                        let r = if i == 2 { s.filter.noise.heading_noise } else { s.filter.noise.tilt_noise };
                        let g = c.correct(i, 1.0, crate::model::noise::per_sample_variance(r, dm), dm);
                        let mut ci = Matrix6::<Real>::identity();
                        for row in 0..6 {
                            ci[(row, i)] -= g[row];
                        }
                        corr = ci * corr;
                    }
                    // One period of the slower of the two streams.
                    let (imu_steps, corrections) = if dm >= dt { ((dm / dt).round() as i32, 1) } else { (1, (dt / dm).round() as i32) };
                    let m: Matrix6<Real> = corr.pow(corrections as u32) * phi.pow(imu_steps as u32);
                    let rho = m.complex_eigenvalues().iter().map(|z| z.norm()).fold(0.0, Real::max);
                    worst = worst.max(rho);
                    assert!(rho < 1.0, "spectral radius {rho} at imu {imu_hz} Hz, measurements {meas_hz} Hz");
                }
            }
        }
        assert!(worst > 0.5, "the check must not be vacuous: {worst}");
    }

    /// The GPS acceleration as the only measurement (an aircraft while GPS aids): the sampled
    /// error dynamics over one 1 s epoch, `(I − K H) Φ` with the exact vector gain `K`, are
    /// stable except for what `ν = φ × f̄` cannot see: the rotation about `f̄`, and the bias
    /// behind it. Level, that is the heading (two unit moduli); banked, the heading is observed
    /// and one unit modulus is left (the direction along `f̄`, observed as the attitude varies).
    #[test]
    fn gps_acceleration_alone_observes_heading_in_turns() {
        use crate::linalg::expm;
        use crate::math::rotation::{dcm_from_euler, skew};
        let g = 9.80665;
        for &(bank, rate, unit) in &[(0.0, 0.0, 2), (0.5, 0.15, 1), (-0.8, -0.3, 1)] {
            let s = MpoSettings { q_scale: 100.0, ..Default::default() };
            let e = Euler::new(bank, 0.05, 1.0);
            let w = Vector3::new(0.0, rate * bank.sin(), rate * bank.cos());
            // Coordinated turn: the specific force is along the body z axis.
            let f_n = dcm_from_euler(&e) * Vector3::new(0.0, 0.0, -g / bank.cos());
            let (st, ct, sp, cp) = (e.pitch.sin(), e.pitch.cos(), e.yaw.sin(), e.yaw.cos());
            let m = Matrix3::new(ct * cp, -sp, 0.0, ct * sp, cp, 0.0, -st, 0.0, 1.0);
            let mut h = Matrix3x6::zeros();
            h.fixed_view_mut::<3, 3>(0, 0).copy_from(&(-skew(&f_n) * m));
            let r = 2.0 * (0.2 as Real).powi(2) + (0.05 as Real).powi(2);
            let mut c = MpoCorrection::new(&s);
            c.init(&s.filter, &Matrix6::identity());
            c.linearise(&s.filter, &e, &w);
            let dx = c.vector(&s.filter, &h, &Vector3::zeros(), r, 1.0).unwrap();
            assert_eq!(dx, Vector6::zeros());
            assert!(c.present(GPS_KIND) && !c.present(TILT_KIND) && !c.present(HEADING_KIND));
            let kd = c.model.vector_gain(GPS_ROWS, 1.0, 1.0).unwrap();
            let k = Matrix6x2::from_fn(|a, b| kd[(a, b)]);
            let phi = expm(&(&c.model.f * 1.0)).unwrap();
            let phi = Matrix6::from_fn(|a, b| phi[(a, b)]);
            // The gain acts on the projected residual `B ν = B H δx`.
            let step = (Matrix6::identity() - k * c.gps_h) * phi;
            let mods: Vec<Real> = step.complex_eigenvalues().iter().map(|z| z.norm()).collect();
            assert!(mods.iter().all(|&m| m < 1.0 + 1e-6), "bank {bank}: moduli {mods:?}");
            let stuck = mods.iter().filter(|&&m| m > 0.999).count();
            assert_eq!(stuck, unit, "bank {bank}: moduli {mods:?}");
            // The observed modes settle within a minute of epochs.
            assert!(mods.iter().filter(|&&m| m <= 0.999).all(|&m| m < 0.99), "bank {bank}: moduli {mods:?}");
        }
    }

    /// The mean specific force (NED) and the GPS acceleration's `H = −[f̄×] M` in a
    /// coordinated turn at the attitude `e`.
    fn turn_h(e: &Euler) -> (Vector3<Real>, Matrix3x6<Real>) {
        use crate::math::rotation::{dcm_from_euler, skew};
        let f_n = dcm_from_euler(e) * Vector3::new(0.0, 0.0, -9.80665 / e.roll.cos());
        let (st, ct, sp, cp) = (e.pitch.sin(), e.pitch.cos(), e.yaw.sin(), e.yaw.cos());
        let m = Matrix3::new(ct * cp, -sp, 0.0, ct * sp, cp, 0.0, -st, 0.0, 1.0);
        let mut h = Matrix3x6::zeros();
        h.fixed_view_mut::<3, 3>(0, 0).copy_from(&(-skew(&f_n) * m));
        (f_n, h)
    }

    /// The GPS plane: orthonormal axes orthogonal to `f̄`; the residual along `f̄` moves nothing;
    /// the projected `H` does not depend on the heading, so the same turn at another heading
    /// designs no new gain (on-change policy), and its increment equals that of an MPO designed
    /// afresh at that heading.
    #[test]
    fn gps_plane_is_the_observed_plane_and_heading_free() {
        let s = MpoSettings::default();
        let r = 0.1;
        let w = Vector3::new(0.0, 0.05, 0.1);
        let (e1, e2) = (Euler::new(0.4, 0.05, 1.0), Euler::new(0.4, 0.05, -2.5));
        let (f1, h1) = turn_h(&e1);
        let (_, h2) = turn_h(&e2);
        let b = gps_plane(&h1, e1.yaw).unwrap();
        assert!((b * b.transpose() - nalgebra::Matrix2::identity()).norm() < 1e-12);
        assert!((b * f1).norm() < 1e-12 * f1.norm());
        // `H` seen in the plane: heading-free.
        let p2 = gps_plane(&h2, e2.yaw).unwrap() * h2;
        assert!((b * h1 - p2).norm() < 1e-12 * h1.norm(), "{} vs {}", b * h1, p2);
        let mut c = MpoCorrection::new(&s);
        c.init(&s.filter, &Matrix6::identity());
        c.predict(&s.filter, &e1, &w, 0.01);
        assert!(c.vector(&s.filter, &h1, &f1, r, 1.0).unwrap().norm() < 1e-12);
        // A residual of a true attitude error at the second heading.
        let dx = Vector6::new(0.01, -0.02, 0.03, 0.0, 0.0, 0.0);
        let nu = h2 * dx;
        let computed = c.stats().computed;
        c.predict(&s.filter, &e2, &w, 0.01);
        let inc = c.vector(&s.filter, &h2, &nu, r, 1.0).unwrap();
        assert_eq!(c.stats().computed, computed, "a new heading alone must not redesign");
        let mut fresh = MpoCorrection::new(&s);
        fresh.init(&s.filter, &Matrix6::identity());
        fresh.predict(&s.filter, &e2, &w, 0.01);
        let expected = fresh.vector(&s.filter, &h2, &nu, r, 1.0).unwrap();
        assert!(inc.norm() > 1e-4 && (inc - expected).norm() < 1e-9 * inc.norm(), "{inc} vs {expected}");
    }
}
