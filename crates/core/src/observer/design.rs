//! The generic Model Predictive Observer correction over a linearised model `(F, G, H)`, used
//! by the error-state MPO ([`crate::filter::error_state::esmpo`]) and meant for the Euler-angle MPO as well.
//!
//! [`ModelMpo`] holds a model `ẋ = F x + G w`, `y = H x + v` with weights `Q_c` (of `w`) and
//! `R` (continuous-time, of `v`; diagonal), designs the gain `L = K_mpc(Fᵀ, Hᵀ, G Q_c Gᵀ, R)ᵀ`
//! ([`ObserverWorkspace`]: Kautz functions at the LQR poles) under a [`GainPolicy`], and
//! gives the exact sampled-data correction of one measured channel: a channel `j` measuring
//! state `i` with innovation `ν` held over its interval `Δ` drives `ẋ = L_j ν`, hence
//! `x += L_j ν (1 − e^{−ℓΔ})/ℓ` with `ℓ = L_ij`, which never overshoots. A measurement whose
//! variance differs from the design's scales `L_j` by the ratio of the continuous-time weights.
//! A vector measurement of channels `J` (rows `H_J`, e.g. the GPS acceleration, which observes
//! the attitude through `−[f̄×]`) has the same exact solution in matrix form
//! ([`vector_gain`](ModelMpo::vector_gain)). Buffers are allocated once; a gain computation
//! reuses them.
use crate::math::real::Real;
use nalgebra::DMatrix;

use crate::math::fmath::{exp, fabs, sqrt};

use crate::observer::mpc::{MpcDesign, MpcError, ObserverWorkspace};

/// When the gain is recomputed.
// The C interface (crates/ffi) hands this type to C as it is: hence a C layout.
#[repr(C, u32)]
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum GainPolicy {
    /// At every IMU step (the paper). In this AHRS the accelerometer is a measurement at every
    /// IMU sample, so "at each measurement" is this policy.
    EveryStep,
    /// At most once per period (s), e.g. once per GPS epoch.
    Periodic(Real),
    /// When the linearisation `F` (or a measurement interval) has changed by more than this
    /// relative Frobenius norm since the last computation, or, for a new `H`, the measurements'
    /// information by more than this relative amount, weighted by the design's covariance
    /// (`ModelMpo`'s on-change test).
    OnChange(Real),
}

/// Gain statistics of a run.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct GainStats {
    pub computed: u64,
    pub failed: u64,
}

/// Design channels: roll, pitch, heading (direct angle measurements), then the two observable
/// directions of the GPS acceleration ([`gps_plane`]).
/// Checks the MPO design settings shared by the Euler-angle and error-state MPOs: horizon `T_p`
/// (s), Kautz terms `N`, exponential weight `alpha` (1/s), `q_scale` and the gain policy.
pub fn validate_design(horizon: Real, terms: usize, alpha: Real, q_scale: Real, policy: GainPolicy) -> Result<(), &'static str> {
    if terms == 0 || terms > 40 {
        return Err("terms must be between 1 and 40");
    }
    crate::ranges::check_ranges(
        &[(horizon, "horizon must be positive (s)"), (q_scale, "q_scale must be positive")],
        &[(alpha, "alpha must be non-negative (1/s)")],
    )?;
    match policy {
        GainPolicy::Periodic(p) if !(p.is_finite() && p > 0.0) => Err("gain_param (the gain period of gain_policy 'periodic') must be positive (s)"),
        GainPolicy::OnChange(t) if !(t.is_finite() && t >= 0.0) => Err("gain_param (the relative tolerance of gain_policy 'on-change') must be non-negative"),
        _ => Ok(()),
    }
}

/// A linearised model with its MPO gain (module docs).
#[derive(Clone, Debug)]
pub struct ModelMpo {
    design: MpcDesign,
    policy: GainPolicy,
    ws: ObserverWorkspace,
    /// `F` (n×n), `G` (n×w), `Q_c` (w×w), `H` (p×n), `R` (p×p, diagonal): set by the owner
    /// before each [`refresh`](Self::refresh).
    pub f: DMatrix<Real>,
    pub g: DMatrix<Real>,
    pub qc: DMatrix<Real>,
    pub h: DMatrix<Real>,
    pub r: DMatrix<Real>,
    q: DMatrix<Real>,
    gq: DMatrix<Real>,
    f_last: DMatrix<Real>,
    h_last: DMatrix<Real>,
    r_last: DMatrix<Real>,
    /// The `H`, `R` whose information change was last evaluated, and that change: between
    /// measurement epochs they stay as they are, so it is evaluated once per epoch.
    h_seen: DMatrix<Real>,
    r_seen: DMatrix<Real>,
    change_seen: Real,
    l: DMatrix<Real>,
    p: DMatrix<Real>,
    have_gain: bool,
    since: Real,
    stats: GainStats,
}

impl ModelMpo {
    /// A model with `n` states, `w` noise inputs and `p` measurements, all matrices zero.
    pub fn new(n: usize, w: usize, p: usize, design: MpcDesign, policy: GainPolicy) -> Self {
        let terms = design.terms;
        Self {
            design,
            policy,
            ws: ObserverWorkspace::new(n, p, terms),
            f: DMatrix::zeros(n, n),
            g: DMatrix::zeros(n, w),
            qc: DMatrix::zeros(w, w),
            h: DMatrix::zeros(p, n),
            r: DMatrix::zeros(p, p),
            q: DMatrix::zeros(n, n),
            gq: DMatrix::zeros(n, w),
            f_last: DMatrix::zeros(n, n),
            h_last: DMatrix::zeros(p, n),
            r_last: DMatrix::zeros(p, p),
            h_seen: DMatrix::zeros(p, n),
            r_seen: DMatrix::zeros(p, p),
            change_seen: 0.0,
            l: DMatrix::zeros(n, p),
            p: DMatrix::zeros(n, n),
            have_gain: false,
            since: 0.0,
            stats: GainStats::default(),
        }
    }

    /// Forgets the gain: the next [`refresh`](Self::refresh) designs one.
    pub fn reset(&mut self) {
        self.have_gain = false;
    }

    /// Whether the policy asks for a new gain, `dt` s after the previous call. `OnChange(tol)`:
    /// the relative Frobenius change of `F`, the largest relative change of a diagonal element
    /// of `R` (a measurement interval, a channel leaving the design), or, when `H` changed (a
    /// vector measurement's direction), the relative change of the measurements' information
    /// ([`information_change`](Self::information_change)), above `tol`.
    fn due(&mut self, dt: Real) -> bool {
        if !self.have_gain {
            return true;
        }
        match self.policy {
            GainPolicy::EveryStep => true,
            GainPolicy::Periodic(period) => self.since + dt >= period,
            GainPolicy::OnChange(tol) => {
                // Without a temporary matrix.
                let diff = |a: &DMatrix<Real>, b: &DMatrix<Real>| sqrt(a.iter().zip(b.iter()).map(|(x, y)| (x - y) * (x - y)).sum::<Real>());
                let dr = (0..self.r.nrows())
                    .map(|i| fabs(self.r[(i, i)] / self.r_last[(i, i)] - 1.0))
                    .fold(0.0, Real::max);
                if diff(&self.f, &self.f_last) > tol * self.f_last.norm().max(1e-9) || dr > tol {
                    return true;
                }
                if self.h == self.h_last {
                    return false;
                }
                if self.h != self.h_seen || self.r != self.r_seen {
                    self.h_seen.copy_from(&self.h);
                    self.r_seen.copy_from(&self.r);
                    self.change_seen = self.information_change();
                }
                self.change_seen > tol
            }
        }
    }

    /// The change of the information `I = Hᵀ R⁻¹ H` since the last design, relative to it, both
    /// weighted by that design's covariance `P`: `‖P^½ ΔI P^½‖ / ‖P^½ I P^½‖` (Frobenius). A
    /// change of `H` or `R` matters as much as it changes what the design knows in units of what
    /// it does not: a small lateral acceleration after wings-level flight, where the heading
    /// variance is large, counts; the noise of a well-observed tilt does not. (A plain relative
    /// change of `H` is dominated by gravity and sees neither.) Zero when `H` and `R` are those
    /// of the last design, the case at all but measurement epochs.
    fn information_change(&self) -> Real {
        if self.h == self.h_last && self.r == self.r_last {
            return 0.0;
        }
        let info = |h: &DMatrix<Real>, r: &DMatrix<Real>| {
            let w = DMatrix::from_diagonal(&r.diagonal().map(|v| 1.0 / v));
            h.transpose() * w * h
        };
        let last = info(&self.h_last, &self.r_last);
        let delta = info(&self.h, &self.r) - &last;
        // ‖P^½ X P^½‖² = tr(P X P X) for symmetric X, without the square root of P.
        let weighted = |x: &DMatrix<Real>| {
            let px = &self.p * x;
            sqrt((&px * &px).trace().max(0.0))
        };
        let base = weighted(&last);
        if base > 0.0 {
            weighted(&delta) / base
        } else {
            Real::INFINITY
        }
    }

    /// Recomputes the gain if the policy asks for it, `dt` s after the previous call;
    /// `Ok(true)` when it did. On failure the previous gain stays in force.
    pub fn refresh(&mut self, dt: Real) -> Result<bool, MpcError> {
        let result = if self.due(dt) { self.compute().map(|_| true) } else { Ok(false) };
        self.since += dt;
        result
    }

    fn compute(&mut self) -> Result<(), MpcError> {
        self.since = 0.0;
        self.f_last.copy_from(&self.f);
        self.h_last.copy_from(&self.h);
        self.r_last.copy_from(&self.r);
        // Measured against the new design from now on.
        self.h_seen.copy_from(&self.h);
        self.r_seen.copy_from(&self.r);
        self.change_seen = 0.0;
        self.stats.computed += 1;
        // Q = G Q_c Gᵀ without temporaries.
        self.gq.gemm(1.0, &self.g, &self.qc, 0.0);
        let (n, w) = self.g.shape();
        for i in 0..n {
            for j in 0..n {
                self.q[(i, j)] = (0..w).map(|k| self.gq[(i, k)] * self.g[(j, k)]).sum();
            }
        }
        let result = match self.ws.gain(&self.design, &self.f, &self.h, &self.q, &self.r) {
            Ok(l) if l.iter().all(|v| v.is_finite()) => {
                self.l.copy_from(l);
                Ok(())
            }
            Ok(_) => Err(MpcError::SingularOmega),
            Err(e) => Err(e),
        };
        match result {
            Ok(()) => {
                if let Some(lqr) = self.ws.dual().lqr() {
                    self.p.copy_from(&lqr.p);
                }
                self.have_gain = true;
            }
            Err(_) => self.stats.failed += 1,
        }
        result
    }

    /// The gain `L` (n×p) in force.
    pub fn gain(&self) -> &DMatrix<Real> {
        &self.l
    }

    pub fn has_gain(&self) -> bool {
        self.have_gain
    }

    /// The dual Riccati solution of the last design: the Kalman-Bucy covariance of the weights.
    pub fn covariance(&self) -> &DMatrix<Real> {
        &self.p
    }

    pub fn stats(&self) -> GainStats {
        self.stats
    }

    pub fn design(&self) -> &MpcDesign {
        &self.design
    }

    /// The workspace of the last design (Ω, Ψ, poles, LQR).
    pub fn workspace(&self) -> &ObserverWorkspace {
        &self.ws
    }

    /// Writes into `out` (n) the state increment of channel `j`, which measures state `i`,
    /// for the innovation `nu` held over `dt` s; `scale` is the design's continuous-time
    /// weight over this measurement's. Zero before the first gain.
    pub fn increment(&self, j: usize, i: usize, nu: Real, scale: Real, dt: Real, out: &mut [Real]) {
        if !self.have_gain {
            out.fill(0.0);
            return;
        }
        let ell = self.l[(i, j)] * scale;
        let factor = if ell * dt > 1e-9 { (1.0 - exp(-ell * dt)) / ell } else { dt };
        for (k, o) in out.iter_mut().enumerate() {
            *o = (self.l[(k, j)] * scale) * (nu * factor);
        }
    }

    /// The gain `K` (n×m) of the vector measurement of the channels `rows` (m of them): the
    /// state increment is `K ν` for the innovation `ν` held over `dt` s. Held, `ν` drives
    /// `ẋ = L_J e` with the innovation `e = ν − H_J (x − x₀)`, so `ė = −A e`, `A = H_J L_J`, and
    /// `K = L_J ∫₀^dt e^{−A s} ds` (for one direct channel the scalar formula of
    /// [`increment`](Self::increment)); `scale` as there. The integral is the top-right block
    /// of `exp([[−A, I], [0, 0]] dt)`. Zero before the first gain; `None` if the exponential
    /// fails (non-finite input).
    pub fn vector_gain(&self, rows: core::ops::Range<usize>, scale: Real, dt: Real) -> Option<DMatrix<Real>> {
        let (n, m) = (self.l.nrows(), rows.len());
        if !self.have_gain {
            return Some(DMatrix::zeros(n, m));
        }
        let lj = self.l.columns(rows.start, m) * scale;
        let a = self.h.rows(rows.start, m) * &lj;
        let mut big = DMatrix::zeros(2 * m, 2 * m);
        big.view_mut((0, 0), (m, m)).copy_from(&(-a * dt));
        big.view_mut((0, m), (m, m)).fill_with_identity();
        big.view_mut((0, m), (m, m)).scale_mut(dt);
        let e = crate::linalg::expm(&big).ok()?;
        Some(lj * e.view((0, m), (m, m)))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// For one direct channel the vector gain is the scalar exact solution; for two channels
    /// it matches a fine Euler integration of the held-innovation dynamics `ẋ = L (ν − H x)`.
    #[test]
    fn vector_gain_is_the_exact_held_innovation_solution() {
        let mut m = ModelMpo::new(4, 4, 2, MpcDesign::new(2.0, 4), GainPolicy::EveryStep);
        for k in 0..2 {
            m.f[(k, k + 2)] = -1.0;
            m.g[(k, k)] = 1.0;
            m.g[(k + 2, k + 2)] = 1.0;
            m.qc[(k, k)] = 1e-3;
            m.qc[(k + 2, k + 2)] = 1e-6;
            m.r[(k, k)] = 1e-3;
        }
        m.h[(0, 0)] = 1.0;
        m.h[(1, 0)] = 0.6;
        m.h[(1, 1)] = 0.8;
        assert!(m.refresh(0.0).unwrap());
        let (scale, dt) = (0.7, 0.9);
        // One channel measuring state 0 directly.
        let k1 = m.vector_gain(0..1, scale, dt).unwrap();
        let mut inc = [0.0; 4];
        m.increment(0, 0, 1.0, scale, dt, &mut inc);
        for i in 0..4 {
            assert!((k1[(i, 0)] - inc[i]).abs() < 1e-12 * inc[0].abs(), "{k1} vs {inc:?}");
        }
        // Both channels against a fine integration.
        let k2 = m.vector_gain(0..2, scale, dt).unwrap();
        let nu = nalgebra::DVector::from_vec(vec![0.3, -0.2]);
        let l = m.gain() * scale;
        let mut x = nalgebra::DVector::zeros(4);
        let n = 200_000;
        for _ in 0..n {
            let e = &nu - &m.h * &x;
            x += &l * e * (dt / n as Real);
        }
        assert!((&k2 * &nu - &x).norm() < 1e-5 * x.norm(), "{} vs {}", &k2 * &nu, x);
    }

    /// The on-change policy follows the information `Hᵀ R⁻¹ H`: rotating two equally weighted
    /// channels into each other (a large change of `H`) designs nothing, scaling `H` by √2
    /// (information doubled: change 1, in closed form) designs a new gain.
    #[test]
    fn on_change_follows_the_information() {
        let mut m = ModelMpo::new(2, 2, 2, MpcDesign::new(2.0, 4), GainPolicy::OnChange(0.05));
        m.f[(0, 1)] = -1.0;
        for k in 0..2 {
            m.g[(k, k)] = 1.0;
            m.qc[(k, k)] = 1e-3;
            m.r[(k, k)] = 1e-2;
        }
        m.h[(0, 0)] = 0.6;
        m.h[(0, 1)] = 0.8;
        m.h[(1, 0)] = -0.8;
        m.h[(1, 1)] = 0.6;
        assert!(m.refresh(0.01).unwrap());
        let h0 = m.h.clone();
        // Rows rotated by 90°: the same information.
        m.h.row_mut(0).copy_from(&h0.row(1));
        m.h.row_mut(1).copy_from(&(-h0.row(0)));
        assert!((&m.h - &h0).norm() > 1.0);
        assert!(m.information_change() < 1e-12);
        assert!(!m.refresh(0.01).unwrap());
        m.h.scale_mut((2 as Real).sqrt());
        assert!((m.information_change() - 1.0).abs() < 1e-12, "{}", m.information_change());
        assert!(m.refresh(0.01).unwrap());
        assert_eq!(m.stats().computed, 2);
    }
}
