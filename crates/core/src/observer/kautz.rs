//! Orthonormal Kautz networks (docs/theory.md, paper (37)-(41)).
//!
//! A network for the stable poles `p_1, ..., p_r` (real poles and complex-conjugate pairs) is a
//! state-space form `K(t) = e^{A_k t} K(0)` of `N` functions (one per real pole, two per pair)
//! that are orthonormal on `[0, ∞)`: `∫_0^∞ K(t) K(t)^T dt = I`. The realisation:
//!
//! - real pole `−a`: block `A_i = [−a]`, `B_i = [√(2a)]`;
//! - pair `−α ± jβ`, `b = 2α`, `c = α² + β²`: `A_i = [[−b, −√c], [√c, 0]]`, `B_i = [√(2b), 0]^T`
//!   (functions `√(2b) s/(s²+bs+c)` and `√(2bc)/(s²+bs+c)`);
//! - `A_k` block lower triangular with diagonal blocks `A_i`, blocks `−B_i B_j^T` below the
//!   diagonal (`j < i`), `K(0) = [B_1; B_2; ...]`.
//!
//! Every block satisfies `A_i + A_i^T + B_i B_i^T = 0`, so `A_k + A_k^T + K(0) K(0)^T = 0`: the
//! Gram matrix (the solution of `A_k W + W A_k^T + K(0) K(0)^T = 0`) is the identity. The pair
//! block stays valid as `β → 0` (a double real pole), so numerically "almost real" pairs from an
//! eigenvalue solver need no special treatment. A single repeated real pole gives Wang's
//! Laguerre network.
//!
//! For documentation and tests the module also provides the classical Laplace-domain Kautz
//! functions of (37) with the all-pass numerators restored, and the paper's printed version
//! (numerator `(s − p)` dropped), which is not orthonormal.
//!
//! Available with the `std` feature only (dynamically sized matrices need an allocator).

use crate::math::real::Real;
use alloc::vec;
use alloc::vec::Vec;

use crate::linalg::{self, Expm, LinalgError};
use crate::math::fmath::sqrt;
use core::fmt;
use nalgebra::{Complex, DMatrix, DVector};

/// A stable pole (or pole pair) of a Kautz network.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Pole {
    /// Real pole at `s = −a`, `a > 0` (1/s).
    Real(Real),
    /// Complex-conjugate pair `s = −alpha ± j beta`, `alpha > 0`, `beta ≥ 0` (1/s, rad/s).
    Pair { alpha: Real, beta: Real },
}

impl Pole {
    /// Number of basis functions the pole contributes (1 or 2).
    pub fn terms(&self) -> usize {
        match self {
            Pole::Real(_) => 1,
            Pole::Pair { .. } => 2,
        }
    }

    fn validate(&self) -> Result<(), KautzError> {
        let ok = match *self {
            Pole::Real(a) => a.is_finite() && a > 0.0,
            Pole::Pair { alpha, beta } => alpha.is_finite() && beta.is_finite() && alpha > 0.0,
        };
        if ok {
            Ok(())
        } else {
            Err(KautzError::UnstablePole)
        }
    }
}

/// Errors of the Kautz constructions.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum KautzError {
    /// No poles given.
    NoPoles,
    /// A pole is not strictly stable or not finite.
    UnstablePole,
    /// Buffer or argument dimensions do not agree.
    Dimension,
    /// A linear-algebra step failed.
    Linalg(LinalgError),
}

impl fmt::Display for KautzError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            KautzError::NoPoles => f.write_str("Kautz network needs at least one pole"),
            KautzError::UnstablePole => f.write_str("Kautz poles must be finite with negative real part"),
            KautzError::Dimension => f.write_str("Kautz network dimensions do not agree"),
            KautzError::Linalg(e) => write!(f, "Kautz network: {e}"),
        }
    }
}

#[cfg(feature = "std")]
impl std::error::Error for KautzError {}

impl From<LinalgError> for KautzError {
    fn from(e: LinalgError) -> Self {
        KautzError::Linalg(e)
    }
}

/// Total number of functions of a pole list.
pub fn total_terms(poles: &[Pole]) -> usize {
    poles.iter().map(Pole::terms).sum()
}

/// Writes the network matrix `A_k` (N×N) and `K(0)` (N) of `poles` into caller buffers of size
/// `N = total_terms(poles)` (allocation free; used at every MPC gain computation).
pub fn build_network_into(poles: &[Pole], a: &mut DMatrix<Real>, k0: &mut DVector<Real>) -> Result<(), KautzError> {
    if poles.is_empty() {
        return Err(KautzError::NoPoles);
    }
    let n = total_terms(poles);
    if a.shape() != (n, n) || k0.len() != n {
        return Err(KautzError::Dimension);
    }
    a.fill(0.0);
    k0.fill(0.0);
    let mut row = 0;
    for pole in poles {
        pole.validate()?;
        match *pole {
            Pole::Real(p) => {
                a[(row, row)] = -p;
                k0[row] = sqrt(2.0 * p);
            }
            Pole::Pair { alpha, beta } => {
                let b = 2.0 * alpha;
                let sc = sqrt(alpha * alpha + beta * beta);
                a[(row, row)] = -b;
                a[(row, row + 1)] = -sc;
                a[(row + 1, row)] = sc;
                k0[row] = sqrt(2.0 * b);
            }
        }
        // Coupling to all earlier functions: −B_i B_j^T, i.e. −k0[r] k0[c] for c < row.
        for r in row..row + pole.terms() {
            for c in 0..row {
                a[(r, c)] = -k0[r] * k0[c];
            }
        }
        row += pole.terms();
    }
    Ok(())
}

/// An orthonormal Kautz network `K(t) = e^{A_k t} K(0)`.
#[derive(Debug, Clone, PartialEq)]
pub struct KautzNetwork {
    a: DMatrix<Real>,
    k0: DVector<Real>,
}

impl KautzNetwork {
    /// Network for the given poles (in the given order: function `i` carries the all-pass
    /// factors of the poles before it).
    pub fn new(poles: &[Pole]) -> Result<Self, KautzError> {
        let n = total_terms(poles);
        let mut a = DMatrix::zeros(n, n);
        let mut k0 = DVector::zeros(n);
        build_network_into(poles, &mut a, &mut k0)?;
        Ok(KautzNetwork { a, k0 })
    }

    /// Wang's Laguerre network: `n` functions of the real pole `−p` (`−p` on the diagonal,
    /// `−2p` below, `K(0) = √(2p)·1`), i.e. `√(2p) (s−p)^{i−1}/(s+p)^i`.
    pub fn laguerre(p: Real, n: usize) -> Result<Self, KautzError> {
        Self::new(&vec![Pole::Real(p); n])
    }

    /// Number of functions `N`.
    pub fn len(&self) -> usize {
        self.k0.len()
    }

    /// Always false: a network has at least one function.
    pub fn is_empty(&self) -> bool {
        self.k0.is_empty()
    }

    /// The network matrix `A_k` (N×N, block lower triangular).
    pub fn a(&self) -> &DMatrix<Real> {
        &self.a
    }

    /// `K(0)` (N).
    pub fn k0(&self) -> &DVector<Real> {
        &self.k0
    }

    /// `K(t) = e^{A_k t} K(0)` at `t ≥ 0` seconds.
    pub fn eval(&self, t: Real) -> Result<DVector<Real>, KautzError> {
        let n = self.len();
        let mut e = DMatrix::zeros(n, n);
        Expm::new(n).compute(&self.a, t, &mut e)?;
        Ok(e * &self.k0)
    }

    /// Gram matrix `∫_0^∞ K K^T dt`, from `A_k W + W A_k^T + K(0) K(0)^T = 0` (the identity for
    /// a correct network).
    pub fn gram(&self) -> Result<DMatrix<Real>, KautzError> {
        let rhs = -(&self.k0 * self.k0.transpose());
        Ok(linalg::solve_lyapunov(&self.a, &rhs)?)
    }

    /// Laplace transform `K(s) = (sI − A_k)^{-1} K(0)` at a complex `s` (not a pole).
    pub fn laplace(&self, s: Complex<Real>) -> Result<DVector<Complex<Real>>, KautzError> {
        let n = self.len();
        let m = DMatrix::from_fn(n, n, |i, j| {
            Complex::new(if i == j { 1.0 } else { 0.0 }, 0.0) * s - Complex::new(self.a[(i, j)], 0.0)
        });
        let rhs = self.k0.map(|v| Complex::new(v, 0.0));
        m.lu().solve(&rhs).ok_or(KautzError::Linalg(LinalgError::Singular))
    }

    /// Kautz model (38)-(40) of the impulse response `g(t) = c^T e^{A t} b` of a stable system:
    /// the coefficients `θ = ∫_0^∞ g(t) K(t) dt`, so that `g ≈ θ^T K(t)`, exactly so when the
    /// network's poles include all of `A`'s. Computed from the Sylvester equation
    /// `A X + X A_k^T + b K(0)^T = 0`, `θ = X^T c`.
    pub fn project_impulse_response(
        &self,
        a: &DMatrix<Real>,
        b: &DVector<Real>,
        c: &DVector<Real>,
    ) -> Result<DVector<Real>, KautzError> {
        let n = a.nrows();
        if a.ncols() != n || b.len() != n || c.len() != n {
            return Err(KautzError::Dimension);
        }
        let rhs = -(b * self.k0.transpose());
        let x = linalg::solve_sylvester(a, &self.a.transpose(), &rhs)?;
        Ok(x.tr_mul(c))
    }
}

/// A real rational function `num(s)/den(s)`, coefficients in ascending powers of `s`.
#[derive(Debug, Clone, PartialEq)]
pub struct Rational {
    pub num: Vec<Real>,
    pub den: Vec<Real>,
}

fn poly_mul(a: &[Real], b: &[Real]) -> Vec<Real> {
    let mut out = vec![0.0; a.len() + b.len() - 1];
    for (i, x) in a.iter().enumerate() {
        for (j, y) in b.iter().enumerate() {
            out[i + j] += x * y;
        }
    }
    out
}

fn poly_eval(p: &[Real], s: Complex<Real>) -> Complex<Real> {
    p.iter().rev().fold(Complex::new(0.0, 0.0), |acc, &c| acc * s + c)
}

impl Rational {
    /// Value at the complex frequency `s`.
    pub fn eval(&self, s: Complex<Real>) -> Complex<Real> {
        poly_eval(&self.num, s) / poly_eval(&self.den, s)
    }

    fn times(&self, num: &[Real], den: &[Real]) -> Rational {
        Rational { num: poly_mul(&self.num, num), den: poly_mul(&self.den, den) }
    }
}

/// The classical Laplace-domain Kautz functions (37) for `poles`, with every earlier pole's
/// all-pass factor `(s − p)/(s + p)` (for a pair `((s−α)²+β²)/((s+α)²+β²)`) restored:
///
/// - real pole `−p`: `√(2p)/(s + p) · Π`;
/// - pair `−α ± jβ`, `γ = √(α²+β²)`: `√(2α)(s + γ)/((s+α)²+β²) · Π` and
///   `√(2α)(s − γ)/((s+α)²+β²) · Π`,
///
/// `Π` the product of the all-pass factors of the poles before. Orthonormal on `[0, ∞)`.
pub fn classical_kautz(poles: &[Pole]) -> Result<Vec<Rational>, KautzError> {
    kautz_functions(poles, true)
}

/// The paper's printed (37): as [`classical_kautz`] but with the all-pass numerators dropped
/// (`1/(s + p)` in place of `(s − p)/(s + p)`). Kept to demonstrate the erratum (docs/theory.md,
/// item 6): these functions are not orthonormal.
pub fn paper_printed_kautz(poles: &[Pole]) -> Result<Vec<Rational>, KautzError> {
    kautz_functions(poles, false)
}

fn kautz_functions(poles: &[Pole], all_pass_numerator: bool) -> Result<Vec<Rational>, KautzError> {
    if poles.is_empty() {
        return Err(KautzError::NoPoles);
    }
    let mut prefix = Rational { num: vec![1.0], den: vec![1.0] };
    let mut out = Vec::with_capacity(total_terms(poles));
    for pole in poles {
        pole.validate()?;
        match *pole {
            Pole::Real(p) => {
                out.push(prefix.times(&[sqrt(2.0 * p)], &[p, 1.0]));
                let num: &[Real] = if all_pass_numerator { &[-p, 1.0] } else { &[1.0] };
                prefix = prefix.times(num, &[p, 1.0]);
            }
            Pole::Pair { alpha, beta } => {
                let c = alpha * alpha + beta * beta;
                let gamma = sqrt(c);
                let k = sqrt(2.0 * alpha);
                let den = [c, 2.0 * alpha, 1.0];
                out.push(prefix.times(&[k * gamma, k], &den));
                out.push(prefix.times(&[-k * gamma, k], &den));
                let num: &[Real] = if all_pass_numerator { &[c, -2.0 * alpha, 1.0] } else { &[1.0] };
                prefix = prefix.times(num, &den);
            }
        }
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::linalg::testutil::*;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    /// Gram matrix `(1/π) ∫_0^∞ Re(F_i(jω) conj(F_j(jω))) dω` (Parseval) by Gauss-Legendre
    /// quadrature after `ω = ω0 tan θ`: independent of any state-space realisation.
    fn frequency_gram(funcs: &dyn Fn(Complex<Real>) -> Vec<Complex<Real>>, n: usize, w0: Real) -> DMatrix<Real> {
        let mut g = DMatrix::zeros(n, n);
        for (theta, wt) in composite_rule(0.0, crate::math::real::consts::FRAC_PI_2, 200, 12) {
            let w = w0 * theta.tan();
            let jac = w0 / theta.cos().powi(2);
            let f = funcs(Complex::new(0.0, w));
            for i in 0..n {
                for j in 0..n {
                    g[(i, j)] += (f[i] * f[j].conj()).re * jac * wt / crate::math::real::consts::PI;
                }
            }
        }
        g
    }

    fn identity_error(g: &DMatrix<Real>) -> Real {
        (g - DMatrix::identity(g.nrows(), g.ncols())).amax()
    }

    fn random_poles(rng: &mut ChaCha8Rng, count: usize, real_fraction: Real) -> Vec<Pole> {
        (0..count)
            .map(|_| {
                if rng.gen_bool(real_fraction) {
                    Pole::Real(rng.gen_range(0.05..20.0))
                } else {
                    Pole::Pair { alpha: rng.gen_range(0.05..10.0), beta: rng.gen_range(0.0..15.0) }
                }
            })
            .collect()
    }

    #[test]
    fn paper_erratum_printed_37_is_not_orthonormal_restored_is() {
        let poles = [Pole::Real(1.3), Pole::Pair { alpha: 0.7, beta: 2.1 }];
        let restored = classical_kautz(&poles).unwrap();
        let printed = paper_printed_kautz(&poles).unwrap();
        let gr = frequency_gram(&|s| restored.iter().map(|f| f.eval(s)).collect(), 3, 2.0);
        let gp = frequency_gram(&|s| printed.iter().map(|f| f.eval(s)).collect(), 3, 2.0);
        assert!(identity_error(&gr) < 1e-10, "restored: {gr}");
        // docs/theory.md: off-diagonal 0.31 (K1, K2), diagonal 0.18 (K2, K3).
        assert!((gp[(0, 1)] - 0.31).abs() < 5e-3, "{gp}");
        assert!((gp[(1, 1)] - 0.18).abs() < 5e-3 && (gp[(2, 2)] - 0.18).abs() < 5e-3, "{gp}");
        assert!(identity_error(&gp) > 0.3);
    }

    #[test]
    fn classical_kautz_orthonormal_for_random_pole_lists() {
        let mut rng = ChaCha8Rng::seed_from_u64(11);
        for _ in 0..10 {
            let poles = random_poles(&mut rng, 4, 0.5)
                .into_iter()
                .map(|p| match p {
                    // Keep the frequency quadrature well resolved.
                    Pole::Real(a) => Pole::Real(0.3 + a / 10.0),
                    Pole::Pair { alpha, beta } => Pole::Pair { alpha: 0.3 + alpha / 5.0, beta: beta / 5.0 },
                })
                .collect::<Vec<_>>();
            let f = classical_kautz(&poles).unwrap();
            let g = frequency_gram(&|s| f.iter().map(|fi| fi.eval(s)).collect(), f.len(), 1.0);
            assert!(identity_error(&g) < 1e-10, "{poles:?}: {}", identity_error(&g));
        }
    }

    #[test]
    fn network_gram_is_identity_for_every_buildable_basis() {
        let mut rng = ChaCha8Rng::seed_from_u64(12);
        let mut cases: Vec<Vec<Pole>> = Vec::new();
        for count in 1..=8 {
            cases.push(random_poles(&mut rng, count, 1.0)); // real only
            cases.push(random_poles(&mut rng, count, 0.0)); // pairs only
            cases.push(random_poles(&mut rng, count, 0.5)); // mixed
        }
        // Repeated poles (the MPC repeats LQR poles when N exceeds their number), pairs with
        // β = 0 and tiny β (double real poles from an eigen solver), widely spread time scales.
        cases.push(vec![Pole::Pair { alpha: 1.0, beta: 2.0 }; 5]);
        cases.push(vec![Pole::Pair { alpha: 0.5, beta: 0.0 }, Pole::Pair { alpha: 0.5, beta: 1e-9 }]);
        cases.push(vec![Pole::Real(0.01), Pole::Real(100.0), Pole::Pair { alpha: 50.0, beta: 300.0 }]);
        for poles in &cases {
            let net = KautzNetwork::new(poles).unwrap();
            assert_eq!(net.len(), total_terms(poles));
            let g = net.gram().unwrap();
            assert!(identity_error(&g) < 1e-10, "{poles:?}: {}", identity_error(&g));
        }
        for &(p, n) in &[(0.1, 1), (1.0, 5), (3.7, 10), (25.0, 20)] {
            let g = KautzNetwork::laguerre(p, n).unwrap().gram().unwrap();
            assert!(identity_error(&g) < 1e-10);
        }
    }

    #[test]
    fn network_orthonormal_by_time_domain_quadrature() {
        // Independent of the Lyapunov route: integrate K(t) K(t)^T from e^{A_k t} K(0).
        let poles = [Pole::Real(1.3), Pole::Pair { alpha: 0.7, beta: 2.1 }, Pole::Real(0.9), Pole::Pair { alpha: 1.5, beta: 0.4 }];
        let net = KautzNetwork::new(&poles).unwrap();
        let n = net.len();
        let mut g = DMatrix::zeros(n, n);
        let horizon = 60.0; // e^{−2·0.7·60} ≈ 1e-37: the tail is negligible
        let mut e = DMatrix::zeros(n, n);
        let mut ex = Expm::new(n);
        for (t, wt) in composite_rule(0.0, horizon, 300, 12) {
            ex.compute(net.a(), t, &mut e).unwrap();
            let k = &e * net.k0();
            g += &k * k.transpose() * wt;
        }
        assert!(identity_error(&g) < 1e-10, "{}", identity_error(&g));
    }

    #[test]
    fn network_spans_the_classical_functions() {
        // Both are orthonormal bases of the same exponentials, so K_net(s) = U F(s) with U
        // orthogonal, U = <K_net, F> (frequency-domain inner products).
        let poles = [Pole::Pair { alpha: 0.7, beta: 2.1 }, Pole::Real(1.3), Pole::Pair { alpha: 0.4, beta: 0.8 }];
        let net = KautzNetwork::new(&poles).unwrap();
        let f = classical_kautz(&poles).unwrap();
        let n = net.len();
        let both = |s: Complex<Real>| {
            let mut v: Vec<Complex<Real>> = net.laplace(s).unwrap().iter().copied().collect();
            v.extend(f.iter().map(|fi| fi.eval(s)));
            v
        };
        let g = frequency_gram(&both, 2 * n, 1.0);
        let u = g.view((0, n), (n, n)).into_owned();
        assert!(identity_error(&(&u * u.transpose())) < 1e-10);
        for s in [Complex::new(0.3, 1.1), Complex::new(2.0, -0.5), Complex::new(0.0, 7.0)] {
            let kn = net.laplace(s).unwrap();
            let fs: Vec<Complex<Real>> = f.iter().map(|fi| fi.eval(s)).collect();
            for i in 0..n {
                let mapped: Complex<Real> = (0..n).map(|j| fs[j] * u[(i, j)]).sum();
                assert!((mapped - kn[i]).norm() < 1e-9);
            }
        }
    }

    #[test]
    fn laguerre_is_wangs_network_and_matches_closed_form() {
        let (p, n) = (1.7, 6);
        let net = KautzNetwork::laguerre(p, n).unwrap();
        let wang = DMatrix::from_fn(n, n, |i, j| if i == j { -p } else if i > j { -2.0 * p } else { 0.0 });
        assert!((net.a() - wang).amax() < 1e-15);
        assert!(net.k0().iter().all(|&v| (v - (2.0 * p).sqrt()).abs() < 1e-15));
        // l_i(t) = √(2p) e^{−pt} L_{i−1}(2pt), L_k the Laguerre polynomials.
        for &t in &[0.0, 0.3, 1.0, 4.0] {
            let k = net.eval(t).unwrap();
            let x = 2.0 * p * t;
            let (mut l0, mut l1) = (1.0, 1.0 - x);
            for i in 0..n {
                let li = if i == 0 { l0 } else { l1 };
                let expect = (2.0 * p).sqrt() * (-p * t).exp() * li;
                assert!((k[i] - expect).abs() < 1e-12, "t={t} i={i}");
                if i >= 1 {
                    let l2 = ((2 * i + 1) as Real - x) * l1 / (i + 1) as Real - i as Real * l0 / (i + 1) as Real;
                    l0 = l1;
                    l1 = l2;
                }
            }
        }
        // The Laguerre Laplace form √(2p)(s−p)^{i−1}/(s+p)^i is the classical Kautz function of
        // the repeated pole.
        let f = classical_kautz(&vec![Pole::Real(p); n]).unwrap();
        let s = Complex::new(0.4, 0.9);
        let kn = net.laplace(s).unwrap();
        for i in 0..n {
            assert!((f[i].eval(s) - kn[i]).norm() < 1e-12);
        }
    }

    #[test]
    fn kautz_model_with_the_systems_own_poles_is_exact() {
        // g(t) = c^T e^{At} b with poles −0.8, −2 ± 1.5j, −3.
        let mut rng = ChaCha8Rng::seed_from_u64(13);
        let d = DMatrix::from_row_slice(4, 4, &[-0.8, 0.0, 0.0, 0.0, 0.0, -2.0, 1.5, 0.0, 0.0, -1.5, -2.0, 0.0, 0.0, 0.0, 0.0, -3.0]);
        let v = random_matrix(&mut rng, 4, 4) + DMatrix::identity(4, 4) * 2.0;
        let a = &v * d * v.clone().try_inverse().unwrap();
        let b = DVector::from_fn(4, |_, _| rng.gen_range(-1.0..1.0));
        let c = DVector::from_fn(4, |_, _| rng.gen_range(-1.0..1.0));
        let own = [Pole::Pair { alpha: 2.0, beta: 1.5 }, Pole::Real(3.0), Pole::Real(0.8)];
        let net = KautzNetwork::new(&own).unwrap();
        let theta = net.project_impulse_response(&a, &b, &c).unwrap();
        for &t in &[0.0, 0.2, 1.0, 3.0, 10.0] {
            let g = (c.transpose() * (&a * t).exp() * &b)[(0, 0)];
            let model = theta.dot(&net.eval(t).unwrap());
            assert!((g - model).abs() < 1e-12, "t={t}: {g} vs {model}");
        }
        // Parseval: the energy of g equals |θ|² exactly with its own poles, and is larger than
        // |θ|² (a strict projection) with other poles.
        let wc = linalg::solve_lyapunov(&a, &(-(&b * b.transpose()))).unwrap();
        let energy = (c.transpose() * &wc * &c)[(0, 0)];
        assert!((energy - theta.norm_squared()).abs() < 1e-12 * energy);
        let other = KautzNetwork::new(&[Pole::Real(1.0), Pole::Pair { alpha: 1.0, beta: 1.0 }, Pole::Real(2.0)]).unwrap();
        let theta_other = other.project_impulse_response(&a, &b, &c).unwrap();
        assert!(theta_other.norm_squared() < energy * (1.0 - 1e-6));
    }

    #[test]
    fn invalid_poles_are_rejected() {
        assert_eq!(KautzNetwork::new(&[]).unwrap_err(), KautzError::NoPoles);
        assert_eq!(KautzNetwork::new(&[Pole::Real(0.0)]).unwrap_err(), KautzError::UnstablePole);
        assert_eq!(KautzNetwork::new(&[Pole::Pair { alpha: -1.0, beta: 1.0 }]).unwrap_err(), KautzError::UnstablePole);
        assert_eq!(KautzNetwork::new(&[Pole::Real(Real::NAN)]).unwrap_err(), KautzError::UnstablePole);
        let mut a = DMatrix::zeros(2, 2);
        let mut k0 = DVector::zeros(2);
        assert_eq!(build_network_into(&[Pole::Real(1.0)], &mut a, &mut k0), Err(KautzError::Dimension));
    }
}
