//! Continuous-time model predictive control with the input expanded in an orthonormal Kautz
//! basis (Wang 2009, ch. 6; docs/theory.md) and, by duality, the Model Predictive Observer
//! gain (docs/theory.md).
//!
//! For `xd_dot = A xd + B u` (n states, m inputs) each input's trajectory over the horizon
//! `τ ∈ [0, T_p]` is `u_j(τ) = k(τ)^T η_j` with the same `N`-term network `k(τ) = e^{A_p τ} k(0)`
//! for every input; stacked, `u(τ) = K(τ)^T η`, `K(τ) = I_m ⊗ k(τ)`, `η = [η_1; ...; η_m]`.
//! With `E(τ) = e^{M τ}`, `M = [[A, B K(0)^T], [0, A_b^T]]` (`A_b = I_m ⊗ A_p`), the upper blocks
//! of `E` are the free response `e^{Aτ}` and the input response `Φ(τ)^T`, and the single exact
//! horizon integral `∫_0^{T_p} E^T blkdiag(Q, 0) E dτ` ([`HorizonIntegral`]) holds
//!
//! - `Ω = ∫ Φ Q Φ^T dτ + R_L`, `R_L = R ⊗ I_N` (exact for an infinite horizon; `R = diag(r_j)`
//!   gives the paper's `r_j I` per input),
//! - `Ψ = ∫ Φ Q e^{Aτ} dτ`,
//!
//! the optimal coefficients `η = −Ω^{-1} Ψ xd(0)` and the receding-horizon gain
//! `K_mpc = K(0)^T Ω^{-1} Ψ` (`u = −K_mpc xd`).
//!
//! Exponential data weighting (`alpha > 0`): the design uses `A − αI` and
//! `Q_α = Q + 2α P_∞` (`P_∞` the CARE solution of `(A, B, Q, R)`), which has the same LQR limit
//! and keeps the horizon integrals bounded for unstable plants.
//!
//! Pole choice ([`PoleChoice::Lqr`]): the closed-loop eigenvalues of the LQR design
//! `eig(A − B K_lqr) − α` (the optimal infinite-horizon input is a combination of exactly these
//! exponentials, so with `N` ≥ n terms and a long horizon `K_mpc → K_lqr`). They are ordered
//! slowest first (ascending `|Re λ|`, a complex pair as one unit of two terms) and taken
//! cyclically until `N` terms are filled: with n poles and `N > n` the list repeats from the
//! slowest pole. If a single term remains and the next unit is a pair `−a ± jb`, the real pole
//! `−√(a² + b²)` (same natural frequency) fills it.
//!
//! Available with the `std` feature only (dynamically sized matrices need an allocator).

use crate::math::real::Real;
use alloc::vec::Vec;

use crate::observer::kautz::{self, KautzError, Pole};
use crate::linalg::{self, CareSolution, CareWorkspace, HorizonIntegral, LinalgError};
use crate::math::fmath::{fabs, sqrt};
use core::fmt;
use nalgebra::{DMatrix, DVector};

/// Where the Kautz poles come from.
#[derive(Debug, Clone, PartialEq)]
pub enum PoleChoice {
    /// The LQR closed-loop poles, repeated in the documented order (module docs).
    Lqr,
    /// User-given poles for every input's network; their total number of terms must equal
    /// [`MpcDesign::terms`].
    Given(Vec<Pole>),
}

/// Settings of the MPC (or, by duality, MPO) gain design.
#[derive(Debug, Clone, PartialEq)]
pub struct MpcDesign {
    /// Prediction horizon `T_p` (s), > 0.
    pub horizon: Real,
    /// Number of basis functions per input `N` ≥ 1.
    pub terms: usize,
    /// Exponential weighting rate `α ≥ 0` (1/s); choose `α` above the largest real part of
    /// `A`'s eigenvalues for unstable plants and long horizons.
    pub alpha: Real,
    /// Kautz pole choice.
    pub poles: PoleChoice,
}

impl MpcDesign {
    /// Design with LQR poles and no exponential weighting.
    pub fn new(horizon: Real, terms: usize) -> Self {
        MpcDesign { horizon, terms, alpha: 0.0, poles: PoleChoice::Lqr }
    }
}

/// Errors of the MPC gain computation.
#[derive(Debug, Clone, PartialEq)]
pub enum MpcError {
    /// The named input contains NaN or infinity.
    NonFinite(&'static str),
    /// Matrix dimensions do not match the workspace (expected n, m, N).
    Dimension { n: usize, m: usize, terms: usize },
    /// A design setting is out of range (the message names it).
    InvalidSetting(&'static str),
    /// `Ω` is not numerically positive definite (or its solve overflowed).
    SingularOmega,
    /// The LQR Riccati equation failed (no stabilising solution, non-convergence...).
    Riccati(LinalgError),
    /// The Kautz basis could not be built.
    Basis(KautzError),
    /// The horizon integral failed (overflow: use exponential weighting).
    Integral(LinalgError),
}

impl fmt::Display for MpcError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            MpcError::NonFinite(what) => write!(f, "MPC input `{what}` is not finite"),
            MpcError::Dimension { n, m, terms } => {
                write!(f, "MPC dimensions do not match the workspace (n={n}, m={m}, N={terms})")
            }
            MpcError::InvalidSetting(what) => write!(f, "invalid MPC setting: {what}"),
            MpcError::SingularOmega => f.write_str("MPC matrix Omega is singular"),
            MpcError::Riccati(e) => write!(f, "LQR Riccati equation: {e}"),
            MpcError::Basis(e) => write!(f, "{e}"),
            MpcError::Integral(e) => write!(f, "MPC horizon integral: {e}"),
        }
    }
}

#[cfg(feature = "std")]
impl std::error::Error for MpcError {}

impl From<KautzError> for MpcError {
    fn from(e: KautzError) -> Self {
        MpcError::Basis(e)
    }
}

/// Fills `out` with `terms` Kautz poles from the sorted closed-loop eigenvalues (`re`, `im` as
/// in [`CareSolution`]) shifted by `−shift`, following the rule of the module docs.
pub fn poles_from_eigenvalues(re: &[Real], im: &[Real], shift: Real, terms: usize, out: &mut Vec<Pole>) {
    out.clear();
    let mut filled = 0;
    let mut i = 0;
    while filled < terms && !re.is_empty() {
        let is_pair = im[i] != 0.0 && i + 1 < re.len();
        let a = -re[i] + shift;
        let pole = if !is_pair {
            Pole::Real(a)
        } else if terms - filled == 1 {
            Pole::Real(sqrt(a * a + im[i] * im[i]))
        } else {
            Pole::Pair { alpha: a, beta: fabs(im[i]) }
        };
        filled += pole.terms();
        out.push(pole);
        i += if is_pair { 2 } else { 1 };
        if i >= re.len() {
            i = 0;
        }
    }
}

/// Preallocated buffers for repeated MPC gain computations with fixed `n` states, `m` inputs and
/// `N` terms per input (n ≤ ~10, m ≤ ~3, N ≤ ~10 are the intended sizes).
#[derive(Debug, Clone)]
pub struct MpcWorkspace {
    n: usize,
    m: usize,
    terms: usize,
    care: CareWorkspace,
    lqr: CareSolution,
    lqr_valid: bool,
    a_w: DMatrix<Real>,
    q_w: DMatrix<Real>,
    poles: Vec<Pole>,
    ap: DMatrix<Real>,
    k0: DVector<Real>,
    big_m: DMatrix<Real>,
    w: DMatrix<Real>,
    integral: HorizonIntegral,
    omega: DMatrix<Real>,
    psi: DMatrix<Real>,
    chol: DMatrix<Real>,
    omega_inv_psi: DMatrix<Real>,
    gain: DMatrix<Real>,
}

impl MpcWorkspace {
    /// Workspace for `n` states, `m` inputs and `terms` basis functions per input.
    pub fn new(n: usize, m: usize, terms: usize) -> Self {
        let d = n + m * terms;
        let mn = m * terms;
        MpcWorkspace {
            n,
            m,
            terms,
            care: CareWorkspace::new(n, m),
            lqr: CareSolution::zeros(n, m),
            lqr_valid: false,
            a_w: DMatrix::zeros(n, n),
            q_w: DMatrix::zeros(n, n),
            poles: Vec::with_capacity(terms),
            ap: DMatrix::zeros(terms, terms),
            k0: DVector::zeros(terms),
            big_m: DMatrix::zeros(d, d),
            w: DMatrix::zeros(d, d),
            integral: HorizonIntegral::new(d),
            omega: DMatrix::zeros(mn, mn),
            psi: DMatrix::zeros(mn, n),
            chol: DMatrix::zeros(mn, mn),
            omega_inv_psi: DMatrix::zeros(mn, n),
            gain: DMatrix::zeros(m, n),
        }
    }

    /// `(n, m, N)` of the workspace.
    pub fn dims(&self) -> (usize, usize, usize) {
        (self.n, self.m, self.terms)
    }

    /// Computes `K_mpc` (m×n) for `a` (n×n), `b` (n×m), `q` (n×n symmetric PSD), `r` (m×m
    /// symmetric PD).
    pub fn gain(
        &mut self,
        design: &MpcDesign,
        a: &DMatrix<Real>,
        b: &DMatrix<Real>,
        q: &DMatrix<Real>,
        r: &DMatrix<Real>,
    ) -> Result<&DMatrix<Real>, MpcError> {
        self.lqr_valid = false;
        self.check_inputs(design, a, b, q, r)?;
        let (n, m, nt) = (self.n, self.m, self.terms);
        let alpha = design.alpha;

        let need_lqr = alpha > 0.0 || design.poles == PoleChoice::Lqr;
        if need_lqr {
            self.care.solve(a, b, q, r, &mut self.lqr).map_err(MpcError::Riccati)?;
            self.lqr_valid = true;
        }
        self.a_w.copy_from(a);
        self.q_w.copy_from(q);
        if alpha > 0.0 {
            for i in 0..n {
                self.a_w[(i, i)] -= alpha;
            }
            self.q_w += &self.lqr.p * (2.0 * alpha);
        }

        match &design.poles {
            PoleChoice::Lqr => poles_from_eigenvalues(&self.lqr.eig_re, &self.lqr.eig_im, alpha, nt, &mut self.poles),
            PoleChoice::Given(p) => {
                if kautz::total_terms(p) != nt {
                    return Err(MpcError::InvalidSetting("given poles must provide exactly `terms` functions"));
                }
                self.poles.clear();
                self.poles.extend_from_slice(p);
            }
        }
        kautz::build_network_into(&self.poles, &mut self.ap, &mut self.k0)?;

        // M = [[A_w, B K(0)^T], [0, A_b^T]], W = blkdiag(Q_w, 0).
        self.big_m.fill(0.0);
        self.w.fill(0.0);
        for j in 0..n {
            for i in 0..n {
                self.big_m[(i, j)] = self.a_w[(i, j)];
                self.w[(i, j)] = self.q_w[(i, j)];
            }
        }
        for inp in 0..m {
            let off = n + inp * nt;
            for c in 0..nt {
                for i in 0..n {
                    self.big_m[(i, off + c)] = b[(i, inp)] * self.k0[c];
                }
                for rr in 0..nt {
                    self.big_m[(off + rr, off + c)] = self.ap[(c, rr)];
                }
            }
        }
        self.integral
            .compute(&self.big_m, &self.w, design.horizon)
            .map_err(MpcError::Integral)?;
        let total = self.integral.integral();

        // Ω = ∫ Φ Q Φ^T + R ⊗ I_N, Ψ = ∫ Φ Q e^{Aτ}.
        let mn = m * nt;
        self.omega.copy_from(&total.view((n, n), (mn, mn)));
        for i in 0..m {
            for j in 0..m {
                for c in 0..nt {
                    self.omega[(i * nt + c, j * nt + c)] += r[(i, j)];
                }
            }
        }
        self.psi.copy_from(&total.view((n, 0), (mn, n)));

        self.chol.copy_from(&self.omega);
        linalg::cholesky_factor(&mut self.chol).map_err(|_| MpcError::SingularOmega)?;
        self.omega_inv_psi.copy_from(&self.psi);
        linalg::cholesky_solve(&self.chol, &mut self.omega_inv_psi);

        // K_mpc = K(0)^T Ω^{-1} Ψ: row j is k(0)^T times rows jN..(j+1)N.
        for inp in 0..m {
            for col in 0..n {
                let mut s = 0.0;
                for c in 0..nt {
                    s += self.k0[c] * self.omega_inv_psi[(inp * nt + c, col)];
                }
                self.gain[(inp, col)] = s;
            }
        }
        if linalg::all_finite(&self.gain) && linalg::all_finite(&self.omega_inv_psi) {
            Ok(&self.gain)
        } else {
            Err(MpcError::SingularOmega)
        }
    }

    fn check_inputs(
        &self,
        design: &MpcDesign,
        a: &DMatrix<Real>,
        b: &DMatrix<Real>,
        q: &DMatrix<Real>,
        r: &DMatrix<Real>,
    ) -> Result<(), MpcError> {
        let (n, m) = (self.n, self.m);
        if a.shape() != (n, n) || b.shape() != (n, m) || q.shape() != (n, n) || r.shape() != (m, m) || design.terms != self.terms {
            return Err(MpcError::Dimension { n, m, terms: self.terms });
        }
        for (mat, name) in [(a, "A"), (b, "B"), (q, "Q"), (r, "R")] {
            if !linalg::all_finite(mat) {
                return Err(MpcError::NonFinite(name));
            }
        }
        if !(design.horizon.is_finite() && design.horizon > 0.0) {
            return Err(MpcError::InvalidSetting("horizon must be finite and > 0"));
        }
        if !(design.alpha.is_finite() && design.alpha >= 0.0) {
            return Err(MpcError::InvalidSetting("alpha must be finite and >= 0"));
        }
        if design.terms == 0 {
            return Err(MpcError::InvalidSetting("terms must be >= 1"));
        }
        Ok(())
    }

    /// The gain of the last successful [`gain`](Self::gain) call.
    pub fn last_gain(&self) -> &DMatrix<Real> {
        &self.gain
    }

    /// `Ω` (mN×mN) of the last computation.
    pub fn omega(&self) -> &DMatrix<Real> {
        &self.omega
    }

    /// `Ψ` (mN×n) of the last computation.
    pub fn psi(&self) -> &DMatrix<Real> {
        &self.psi
    }

    /// Optimal coefficients `η = −Ω^{-1} Ψ xd(0)` (mN) of the last computation.
    pub fn coefficients(&self, x0: &DVector<Real>) -> DVector<Real> {
        -(&self.omega_inv_psi * x0)
    }

    /// The per-input network `(A_p, k(0))` of the last computation.
    pub fn basis(&self) -> (&DMatrix<Real>, &DVector<Real>) {
        (&self.ap, &self.k0)
    }

    /// The Kautz poles of the last computation (before the shift by `α` is undone: these are
    /// the poles of the weighted design).
    pub fn poles(&self) -> &[Pole] {
        &self.poles
    }

    /// The LQR solution of `(A, B, Q, R)` if the last computation needed it (LQR poles or
    /// `α > 0`).
    pub fn lqr(&self) -> Option<&CareSolution> {
        if self.lqr_valid {
            Some(&self.lqr)
        } else {
            None
        }
    }
}

/// `K_mpc` for one system (allocating convenience over [`MpcWorkspace`]).
pub fn mpc_gain(
    design: &MpcDesign,
    a: &DMatrix<Real>,
    b: &DMatrix<Real>,
    q: &DMatrix<Real>,
    r: &DMatrix<Real>,
) -> Result<DMatrix<Real>, MpcError> {
    let mut ws = MpcWorkspace::new(a.nrows(), b.ncols(), design.terms);
    ws.gain(design, a, b, q, r).cloned()
}

/// Buffers for repeated observer-gain computations: `n` states, `p` measurements, `N` terms.
#[derive(Debug, Clone)]
pub struct ObserverWorkspace {
    mpc: MpcWorkspace,
    ft: DMatrix<Real>,
    ht: DMatrix<Real>,
    l: DMatrix<Real>,
}

impl ObserverWorkspace {
    /// Workspace for `n` states, `p` measurements and `terms` functions per dual input.
    pub fn new(n: usize, p: usize, terms: usize) -> Self {
        ObserverWorkspace {
            mpc: MpcWorkspace::new(n, p, terms),
            ft: DMatrix::zeros(n, n),
            ht: DMatrix::zeros(n, p),
            l: DMatrix::zeros(n, p),
        }
    }

    /// Observer gain `L = K_mpc(F^T, H^T, Q, R)^T` (n×p) for `F` (n×n), `H` (p×n), `Q` (n×n,
    /// process-noise-like weight), `R` (p×p, measurement-noise-like weight). With LQR poles and a
    /// long horizon it tends to the steady-state Kalman-Bucy gain `P H^T R^{-1}`.
    pub fn gain(
        &mut self,
        design: &MpcDesign,
        f: &DMatrix<Real>,
        h: &DMatrix<Real>,
        q: &DMatrix<Real>,
        r: &DMatrix<Real>,
    ) -> Result<&DMatrix<Real>, MpcError> {
        let (n, p, terms) = self.mpc.dims();
        if f.shape() != (n, n) || h.shape() != (p, n) {
            return Err(MpcError::Dimension { n, m: p, terms });
        }
        f.transpose_to(&mut self.ft);
        h.transpose_to(&mut self.ht);
        let k = self.mpc.gain(design, &self.ft, &self.ht, q, r)?;
        k.transpose_to(&mut self.l);
        Ok(&self.l)
    }

    /// The dual MPC workspace of the last computation (Ω, Ψ, poles, LQR).
    pub fn dual(&self) -> &MpcWorkspace {
        &self.mpc
    }
}

/// Observer gain `L` (n×p) for one linearisation (allocating convenience over
/// [`ObserverWorkspace`]).
pub fn observer_gain(
    f: &DMatrix<Real>,
    h: &DMatrix<Real>,
    q: &DMatrix<Real>,
    r: &DMatrix<Real>,
    design: &MpcDesign,
) -> Result<DMatrix<Real>, MpcError> {
    let mut ws = ObserverWorkspace::new(f.nrows(), h.nrows(), design.terms);
    ws.gain(design, f, h, q, r).cloned()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::linalg::testutil::*;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    #[derive(Clone, Copy, Debug, PartialEq)]
    enum Kind {
        Stable,
        Marginal,
        Unstable,
    }

    struct System {
        a: DMatrix<Real>,
        b: DMatrix<Real>,
        q: DMatrix<Real>,
        r: DMatrix<Real>,
        alpha: Real,
    }

    /// Random system `A = T D T^{-1}` with a prescribed eigenvalue structure: stable, marginal
    /// (one or two zero eigenvalues, possibly a double-integrator Jordan block) or unstable
    /// (with the exponential weighting α = max Re λ(A) + 0.5).
    fn random_system(rng: &mut ChaCha8Rng, kind: Kind, n: usize, m: usize) -> System {
        let mut d = DMatrix::zeros(n, n);
        let mut i = 0;
        let mut max_re = Real::NEG_INFINITY;
        if kind == Kind::Marginal {
            let zeros = if n >= 3 { rng.gen_range(1..=2) } else { 1 };
            // Two semisimple zero eigenvalues are unreachable from a single input: use the
            // double-integrator Jordan block there.
            if zeros == 2 && (m == 1 || rng.gen_bool(0.5)) {
                d[(0, 1)] = 1.0;
            }
            i = zeros;
            max_re = 0.0;
        }
        while i < n {
            let re = match kind {
                Kind::Unstable if i == 0 => rng.gen_range(0.1..1.5),
                Kind::Unstable => rng.gen_range(-2.0..1.5),
                _ => rng.gen_range(-2.0..-0.1),
            };
            max_re = max_re.max(re);
            if i + 1 < n && rng.gen_bool(0.5) {
                let im = rng.gen_range(0.2..3.0);
                d[(i, i)] = re;
                d[(i + 1, i + 1)] = re;
                d[(i, i + 1)] = im;
                d[(i + 1, i)] = -im;
                i += 2;
            } else {
                d[(i, i)] = re;
                i += 1;
            }
        }
        let t = random_matrix(rng, n, n) + DMatrix::identity(n, n) * 2.0;
        let a = &t * d * t.clone().try_inverse().unwrap();
        System {
            a,
            b: random_matrix(rng, n, m),
            q: random_spd(rng, n),
            r: random_spd(rng, m),
            alpha: if kind == Kind::Unstable { max_re + 0.5 } else { 0.0 },
        }
    }

    fn slowest_time_constant(lqr: &CareSolution) -> Real {
        1.0 / lqr.eig_re.iter().map(|r| r.abs()).fold(Real::INFINITY, Real::min)
    }

    #[test]
    fn omega_and_psi_match_the_sylvester_route_by_quadrature() {
        // Independent of the block exponential: Φ(τ)^T = X e^{A_b^T τ} − e^{Aτ} X with
        // A X − X A_b^T = −B K(0)^T (the paper's (49)-(50)), integrated by Gauss-Legendre.
        let mut rng = ChaCha8Rng::seed_from_u64(21);
        for (kind, alpha) in [(Kind::Stable, 0.0), (Kind::Marginal, 0.0), (Kind::Unstable, 0.0), (Kind::Stable, 0.4)] {
            let (n, m, nt) = (3, 2, 4);
            let sys = random_system(&mut rng, kind, n, m);
            let design = MpcDesign { horizon: 1.5, terms: nt, alpha, poles: PoleChoice::Lqr };
            let mut ws = MpcWorkspace::new(n, m, nt);
            let k = ws.gain(&design, &sys.a, &sys.b, &sys.q, &sys.r).unwrap().clone();
            let (ap, k0) = (ws.basis().0.clone(), ws.basis().1.clone());
            let a_w = &sys.a - DMatrix::identity(n, n) * alpha;
            let q_w = &sys.q + ws.lqr().unwrap().p.clone() * (2.0 * alpha);
            // Stacked basis of all inputs: A_b = I_m ⊗ A_p, K(0) = I_m ⊗ k(0).
            let ab = DMatrix::identity(m, m).kronecker(&ap);
            let kk0 = DMatrix::identity(m, m).kronecker(&DMatrix::from_column_slice(nt, 1, k0.as_slice()));
            let x = linalg::solve_sylvester(&a_w, &(-ab.transpose()), &(-(&sys.b * kk0.transpose()))).unwrap();
            let mut omega = DMatrix::zeros(m * nt, m * nt);
            let mut psi = DMatrix::zeros(m * nt, n);
            for (tau, wt) in composite_rule(0.0, design.horizon, 30, 12) {
                let ea = (&a_w * tau).exp();
                let phi_t = &x * (ab.transpose() * tau).exp() - &ea * &x;
                omega += phi_t.transpose() * &q_w * &phi_t * wt;
                psi += phi_t.transpose() * &q_w * &ea * wt;
            }
            omega += sys.r.kronecker(&DMatrix::identity(nt, nt));
            assert!(rel_diff(ws.omega(), &omega) < 1e-11, "{kind:?}: {}", rel_diff(ws.omega(), &omega));
            assert!(rel_diff(ws.psi(), &psi) < 1e-11, "{kind:?}: {}", rel_diff(ws.psi(), &psi));
            let expect = kk0.transpose() * omega.clone().try_inverse().unwrap() * psi;
            assert!(rel_diff(&k, &expect) < 1e-10);
            // η minimises the quadratic cost: the gradient Ω η + Ψ x0 vanishes.
            let x0 = DVector::from_fn(n, |_, _| rng.gen_range(-1.0..1.0));
            let eta = ws.coefficients(&x0);
            assert!((&omega * &eta + ws.psi() * &x0).amax() < 1e-10 * (ws.psi() * &x0).amax());
        }
    }

    /// Worst relative gain difference over the random systems at the given horizons in slowest
    /// closed-loop time constants (asserting finiteness up to 100 s on the way).
    fn convergence_study(horizons_tc: &[Real]) -> Vec<(Kind, Vec<Real>)> {
        let mut rng = ChaCha8Rng::seed_from_u64(22);
        let mut out = Vec::new();
        for kind in [Kind::Stable, Kind::Marginal, Kind::Unstable] {
            let mut worst = vec![0.0 as Real; horizons_tc.len()];
            for trial in 0..30 {
                let n = 2 + trial % 3;
                let m = 1 + (trial / 3) % 2;
                let sys = random_system(&mut rng, kind, n, m);
                let lqr = linalg::care(&sys.a, &sys.b, &sys.q, &sys.r).unwrap_or_else(|e| panic!("{kind:?} {trial} {e:?} {} {}", sys.a, sys.b));
                let tc = slowest_time_constant(&lqr);
                let mut ws = MpcWorkspace::new(n, m, n);
                for (h, w) in horizons_tc.iter().zip(worst.iter_mut()) {
                    let design = MpcDesign { horizon: h * tc, terms: n, alpha: sys.alpha, poles: PoleChoice::Lqr };
                    let k = ws.gain(&design, &sys.a, &sys.b, &sys.q, &sys.r).unwrap();
                    *w = w.max(rel_diff(k, &lqr.k));
                }
                let design = MpcDesign { horizon: 100.0, terms: n, alpha: sys.alpha, poles: PoleChoice::Lqr };
                let k = ws.gain(&design, &sys.a, &sys.b, &sys.q, &sys.r).unwrap();
                assert!(linalg::all_finite(k), "{kind:?} trial {trial} at 100 s");
                if 100.0 >= 20.0 * tc {
                    assert!(rel_diff(k, &lqr.k) < 1e-6, "{kind:?} trial {trial} at 100 s");
                }
            }
            out.push((kind, worst));
        }
        out
    }

    #[test]
    fn converges_to_lqr_on_random_stable_marginal_unstable_systems() {
        let horizons = [2.0, 5.0, 10.0, 20.0];
        for (kind, worst) in convergence_study(&horizons) {
            eprintln!("{kind:?}: worst relative |K_mpc − K_lqr| at {horizons:?} time constants: {:?}", worst.iter().map(|w| format!("{w:.1e}")).collect::<Vec<_>>());
            assert!(worst[1] <= 5e-2, "{kind:?} at 5 time constants: {}", worst[1]);
            assert!(worst[3] <= 1e-6, "{kind:?} at 20 time constants: {}", worst[3]);
            assert!(worst[0] > worst[1] && worst[1] > worst[2] && worst[2] > worst[3]);
        }
    }

    #[test]
    fn zero_plant_and_repeated_poles_converge() {
        // A = 0 (the Euler kinematics' Jacobian with the gyro reading zero): every pair of
        // eigenvalues of M sums to zero, the case the Lyapunov shortcut cannot handle. It is
        // reachable only with as many inputs as states.
        let mut rng = ChaCha8Rng::seed_from_u64(23);
        let (n, m) = (3, 3);
        let a = DMatrix::zeros(n, n);
        let b = random_matrix(&mut rng, n, m);
        let q = random_spd(&mut rng, n);
        let r = random_spd(&mut rng, m);
        let lqr = linalg::care(&a, &b, &q, &r).unwrap();
        let tc = slowest_time_constant(&lqr);
        for terms in [n, n + 2, 2 * n + 1] {
            let k = mpc_gain(&MpcDesign::new(20.0 * tc, terms), &a, &b, &q, &r).unwrap();
            assert!(rel_diff(&k, &lqr.k) < 1e-6, "terms={terms}: {}", rel_diff(&k, &lqr.k));
        }
        // With fewer inputs the zero plant is not stabilisable: an error, not a gain.
        let b2 = random_matrix(&mut rng, n, 2);
        let r2 = random_spd(&mut rng, 2);
        assert!(matches!(mpc_gain(&MpcDesign::new(5.0, n), &a, &b2, &q, &r2), Err(MpcError::Riccati(_))));
        // Too few terms cannot represent the LQR input: a clearly different gain.
        let k = mpc_gain(&MpcDesign::new(20.0 * tc, 1), &a, &b, &q, &r).unwrap();
        assert!(rel_diff(&k, &lqr.k) > 1e-3);
    }

    #[test]
    fn pole_order_rule() {
        // Eigenvalues slowest first: −0.5 ± 2j, −1, −3.
        let re = [-0.5, -0.5, -1.0, -3.0];
        let im = [2.0, -2.0, 0.0, 0.0];
        let mut out = Vec::new();
        poles_from_eigenvalues(&re, &im, 0.0, 4, &mut out);
        assert_eq!(out, vec![Pole::Pair { alpha: 0.5, beta: 2.0 }, Pole::Real(1.0), Pole::Real(3.0)]);
        // N = 7 > 4: repeat from the slowest; the last single slot takes the pair's modulus.
        poles_from_eigenvalues(&re, &im, 0.0, 7, &mut out);
        let modulus = (0.25 as Real + 4.0).sqrt();
        assert_eq!(
            out,
            vec![
                Pole::Pair { alpha: 0.5, beta: 2.0 },
                Pole::Real(1.0),
                Pole::Real(3.0),
                Pole::Pair { alpha: 0.5, beta: 2.0 },
                Pole::Real(1.0),
            ]
        );
        poles_from_eigenvalues(&re, &im, 0.0, 1, &mut out);
        assert_eq!(out, vec![Pole::Real(modulus)]);
        // The weighting shift moves every pole left by α.
        poles_from_eigenvalues(&re, &im, 0.25, 2, &mut out);
        assert_eq!(out, vec![Pole::Pair { alpha: 0.75, beta: 2.0 }]);
        assert_eq!(kautz::total_terms(&out), 2);
    }

    #[test]
    fn given_poles_reproduce_the_lqr_choice_and_are_checked() {
        let mut rng = ChaCha8Rng::seed_from_u64(24);
        let sys = random_system(&mut rng, Kind::Stable, 4, 2);
        let mut ws = MpcWorkspace::new(4, 2, 6);
        let lqr_design = MpcDesign { horizon: 3.0, terms: 6, alpha: 0.0, poles: PoleChoice::Lqr };
        let k_lqr_poles = ws.gain(&lqr_design, &sys.a, &sys.b, &sys.q, &sys.r).unwrap().clone();
        let poles = ws.poles().to_vec();
        let given = MpcDesign { poles: PoleChoice::Given(poles), ..lqr_design.clone() };
        let k_given = ws.gain(&given, &sys.a, &sys.b, &sys.q, &sys.r).unwrap();
        assert!(rel_diff(k_given, &k_lqr_poles) < 1e-14);
        assert!(ws.lqr().is_none());
        let wrong = MpcDesign { poles: PoleChoice::Given(vec![Pole::Real(1.0)]), ..lqr_design };
        assert!(matches!(ws.gain(&wrong, &sys.a, &sys.b, &sys.q, &sys.r), Err(MpcError::InvalidSetting(_))));
    }

    #[test]
    fn observer_gain_tends_to_kalman_bucy() {
        let mut rng = ChaCha8Rng::seed_from_u64(25);
        for (n, p, kind) in [(4, 2, Kind::Stable), (6, 3, Kind::Marginal), (3, 1, Kind::Unstable)] {
            let sys = random_system(&mut rng, kind, n, p);
            let f = sys.a.clone();
            let h = random_matrix(&mut rng, p, n);
            // Filter Riccati F P + P F^T − P H^T R^{-1} H P + Q = 0 (the dual CARE), L = P H^T R^{-1}.
            let kb = linalg::care(&f.transpose(), &h.transpose(), &sys.q, &sys.r).unwrap();
            let rinv = sys.r.clone().try_inverse().unwrap();
            let res = &f * &kb.p + &kb.p * f.transpose() - &kb.p * h.transpose() * &rinv * &h * &kb.p + &sys.q;
            assert!(res.amax() < 1e-9 * kb.p.amax().max(1.0));
            let l_kb = &kb.p * h.transpose() * &rinv;
            let tc = slowest_time_constant(&kb);
            let design = MpcDesign { horizon: 20.0 * tc, terms: n, alpha: sys.alpha, poles: PoleChoice::Lqr };
            let mut ws = ObserverWorkspace::new(n, p, n);
            let l = ws.gain(&design, &f, &h, &sys.q, &sys.r).unwrap();
            assert_eq!(l.shape(), (n, p));
            assert!(rel_diff(l, &l_kb) < 1e-6, "{kind:?}: {}", rel_diff(l, &l_kb));
            let l2 = observer_gain(&f, &h, &sys.q, &sys.r, &design).unwrap();
            assert!(rel_diff(&l2, &l_kb) < 1e-6);
            // The observer error dynamics F − L H are stable.
            assert!((&f - &l2 * &h).complex_eigenvalues().iter().all(|e| e.re < 0.0));
        }
    }

    #[test]
    fn errors_instead_of_panics_or_nan() {
        let mut rng = ChaCha8Rng::seed_from_u64(26);
        let sys = random_system(&mut rng, Kind::Unstable, 3, 1);
        let mut ws = MpcWorkspace::new(3, 1, 3);
        let design = MpcDesign::new(2.0, 3);
        let mut bad = sys.a.clone();
        bad[(1, 2)] = Real::NAN;
        assert_eq!(ws.gain(&design, &bad, &sys.b, &sys.q, &sys.r).unwrap_err(), MpcError::NonFinite("A"));
        let short = MpcDesign::new(0.0, 3);
        assert!(matches!(ws.gain(&short, &sys.a, &sys.b, &sys.q, &sys.r), Err(MpcError::InvalidSetting(_))));
        let neg = MpcDesign { alpha: -1.0, ..design.clone() };
        assert!(matches!(ws.gain(&neg, &sys.a, &sys.b, &sys.q, &sys.r), Err(MpcError::InvalidSetting(_))));
        assert!(matches!(
            ws.gain(&MpcDesign::new(2.0, 4), &sys.a, &sys.b, &sys.q, &sys.r),
            Err(MpcError::Dimension { .. })
        ));
        // Unreachable unstable mode: no stabilising Riccati solution.
        let a = DMatrix::from_row_slice(3, 3, &[1.0, 0.0, 0.0, 0.0, -1.0, 0.0, 0.0, 0.0, -2.0]);
        let b = DMatrix::from_row_slice(3, 1, &[0.0, 1.0, 1.0]);
        assert!(matches!(ws.gain(&design, &a, &b, &sys.q, &sys.r), Err(MpcError::Riccati(_))));
        // A strongly unstable plant over a long horizon without weighting overflows: reported.
        let fast = &sys.a + DMatrix::identity(3, 3) * 5.0;
        let long = MpcDesign::new(100.0, 3);
        assert_eq!(ws.gain(&long, &fast, &sys.b, &sys.q, &sys.r).unwrap_err(), MpcError::Integral(LinalgError::NonFinite));
        // ... and is fine with the exponential weighting.
        let weighted = MpcDesign { alpha: 7.0, ..long };
        assert!(linalg::all_finite(ws.gain(&weighted, &fast, &sys.b, &sys.q, &sys.r).unwrap()));
    }
}
