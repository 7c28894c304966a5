//! Dense linear-algebra building blocks for the Model Predictive Observer (docs/theory.md):
//! the matrix exponential, Sylvester/Lyapunov solvers, the continuous algebraic Riccati equation
//! (CARE) and the exact horizon integral `∫_0^T e^{M^T τ} W e^{M τ} dτ`.
//!
//! Everything works on `nalgebra::DMatrix<Real>`. The routines that run at every observer step
//! (`Expm`, `HorizonIntegral`, `CareWorkspace`) hold their buffers in reusable workspaces so that a
//! recomputation allocates as little as possible; the free functions are allocating conveniences
//! built on them.
//!
//! nalgebra provides `DMatrix::exp()`, but it allocates on every call and cannot reuse buffers,
//! so the exponential here is an own scaling-and-squaring Padé implementation (Higham 2005) that
//! works in place; the tests compare it with nalgebra's.
//!
//! Part of the gain design (feature `design`: dynamically sized matrices need an allocator).

use crate::math::real::Real;
use alloc::vec;
use alloc::vec::Vec;
use core::fmt;

use crate::math::fmath::{ceil, exp, fabs, ln, log2, powi, sqrt};
/// The matrix types of this module's API (re-exported so that dependants need not name
/// nalgebra themselves).
pub use nalgebra::{DMatrix, DVector};

/// Errors of the linear-algebra routines.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum LinalgError {
    /// An input or a result contains NaN or an infinity (overflow).
    NonFinite,
    /// Operand dimensions do not agree (or a matrix that must be square is not).
    Dimension,
    /// A matrix that must be invertible is numerically singular.
    Singular,
    /// A matrix that must be symmetric positive definite is not.
    NotPositiveDefinite,
    /// An iteration (matrix sign function, Schur decomposition) did not converge.
    NoConvergence,
    /// The Riccati equation has no stabilising solution (e.g. `(A, B)` not stabilisable or
    /// `(Q, A)` with an unobservable mode on the imaginary axis).
    NoStabilisingSolution,
}

impl fmt::Display for LinalgError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let s = match self {
            LinalgError::NonFinite => "non-finite value (NaN or overflow)",
            LinalgError::Dimension => "matrix dimensions do not agree",
            LinalgError::Singular => "matrix is numerically singular",
            LinalgError::NotPositiveDefinite => "matrix is not symmetric positive definite",
            LinalgError::NoConvergence => "iteration did not converge",
            LinalgError::NoStabilisingSolution => "Riccati equation has no stabilising solution",
        };
        f.write_str(s)
    }
}

#[cfg(feature = "std")]
impl std::error::Error for LinalgError {}

/// `dst += alpha · src` (same shapes).
fn add_scaled(dst: &mut DMatrix<Real>, alpha: Real, src: &DMatrix<Real>) {
    for (d, s) in dst.as_mut_slice().iter_mut().zip(src.as_slice()) {
        *d += alpha * s;
    }
}

/// `true` if every entry of `a` is finite.
pub fn all_finite(a: &DMatrix<Real>) -> bool {
    a.iter().all(|v| v.is_finite())
}

/// Matrix 1-norm (maximum absolute column sum).
pub fn norm1(a: &DMatrix<Real>) -> Real {
    a.column_iter()
        .map(|c| c.iter().map(|v| fabs(*v)).sum::<Real>())
        .fold(0.0, Real::max)
}

fn check_square(a: &DMatrix<Real>) -> Result<usize, LinalgError> {
    if a.nrows() == a.ncols() {
        Ok(a.nrows())
    } else {
        Err(LinalgError::Dimension)
    }
}

/// Replaces `a` by its symmetric part `(a + a^T)/2` (removes rounding asymmetry).
pub fn symmetrize(a: &mut DMatrix<Real>) {
    let n = a.nrows();
    for j in 0..n {
        for i in (j + 1)..n {
            let v = 0.5 * (a[(i, j)] + a[(j, i)]);
            a[(i, j)] = v;
            a[(j, i)] = v;
        }
    }
}

// ---------------------------------------------------------------------------------------------
// In-place LU and Cholesky (allocation free; nalgebra's decompositions take their input by value)
// ---------------------------------------------------------------------------------------------

/// In-place LU factorisation with partial pivoting, `P a = L U` (unit lower `L` below the
/// diagonal, `U` on and above). `piv[k]` is the row exchanged with row `k` at step `k`.
/// Returns the base-e logarithm of `|det a|`.
pub fn lu_factor(a: &mut DMatrix<Real>, piv: &mut [usize]) -> Result<Real, LinalgError> {
    let n = check_square(a)?;
    if piv.len() < n {
        return Err(LinalgError::Dimension);
    }
    let s = a.as_mut_slice();
    let mut log_det = 0.0;
    for k in 0..n {
        let mut p = k;
        let mut best = fabs(s[k + k * n]);
        for i in (k + 1)..n {
            let v = fabs(s[i + k * n]);
            if v > best {
                best = v;
                p = i;
            }
        }
        if !best.is_finite() {
            return Err(LinalgError::NonFinite);
        }
        if best == 0.0 {
            return Err(LinalgError::Singular);
        }
        piv[k] = p;
        if p != k {
            for j in 0..n {
                s.swap(k + j * n, p + j * n);
            }
        }
        log_det += ln(best);
        let inv = 1.0 / s[k + k * n];
        for v in &mut s[k * n + k + 1..(k + 1) * n] {
            *v *= inv;
        }
        let (left, right) = s.split_at_mut((k + 1) * n);
        let lk = &left[k * n + k + 1..(k + 1) * n];
        for colj in right.chunks_exact_mut(n) {
            let akj = colj[k];
            if akj != 0.0 {
                for (c, &l) in colj[k + 1..].iter_mut().zip(lk) {
                    *c -= l * akj;
                }
            }
        }
    }
    Ok(log_det)
}

/// Solves `a x = b` in place (`b` becomes `x`, any number of columns) from the factors of
/// [`lu_factor`].
pub fn lu_solve(lu: &DMatrix<Real>, piv: &[usize], b: &mut DMatrix<Real>) {
    let n = lu.nrows();
    debug_assert_eq!(b.nrows(), n);
    let l = lu.as_slice();
    let bs = b.as_mut_slice();
    for col in bs.chunks_exact_mut(n) {
        for (k, &p) in piv.iter().enumerate().take(n) {
            col.swap(k, p);
        }
        // Forward substitution with the unit lower factor, column oriented.
        for k in 0..n {
            let v = col[k];
            if v != 0.0 {
                let lk = &l[k * n + k + 1..(k + 1) * n];
                for (c, &lv) in col[k + 1..].iter_mut().zip(lk) {
                    *c -= lv * v;
                }
            }
        }
        for k in (0..n).rev() {
            col[k] /= l[k + k * n];
            let v = col[k];
            if v != 0.0 {
                let uk = &l[k * n..k * n + k];
                for (c, &uv) in col[..k].iter_mut().zip(uk) {
                    *c -= uv * v;
                }
            }
        }
    }
}

/// Solves `a^T x = b` in place from the factors of [`lu_factor`] (`a^T = U^T L^T P`).
pub fn lu_solve_transposed(lu: &DMatrix<Real>, piv: &[usize], b: &mut DMatrix<Real>) {
    let n = lu.nrows();
    debug_assert_eq!(b.nrows(), n);
    let l = lu.as_slice();
    for col in b.as_mut_slice().chunks_exact_mut(n) {
        // U^T y = b: row i of U^T is column i of U above the diagonal.
        for i in 0..n {
            let ui = &l[i * n..i * n + i];
            let dot: Real = ui.iter().zip(col[..i].iter()).map(|(u, y)| u * y).sum();
            col[i] = (col[i] - dot) / l[i * n + i];
        }
        // L^T z = y (unit diagonal): row i of L^T is column i of L below the diagonal.
        for i in (0..n).rev() {
            let li = &l[i * n + i + 1..(i + 1) * n];
            let dot: Real = li.iter().zip(col[i + 1..].iter()).map(|(l, z)| l * z).sum();
            col[i] -= dot;
        }
        for k in (0..n).rev() {
            col.swap(k, piv[k]);
        }
    }
}

/// In-place Cholesky factorisation `a = L L^T` of a symmetric positive definite matrix; the
/// lower triangle of `a` receives `L` (the strict upper triangle is left untouched).
pub fn cholesky_factor(a: &mut DMatrix<Real>) -> Result<(), LinalgError> {
    let n = check_square(a)?;
    for j in 0..n {
        let mut d = a[(j, j)];
        for k in 0..j {
            d -= a[(j, k)] * a[(j, k)];
        }
        if !d.is_finite() {
            return Err(LinalgError::NonFinite);
        }
        if d <= 0.0 {
            return Err(LinalgError::NotPositiveDefinite);
        }
        let d = sqrt(d);
        a[(j, j)] = d;
        for i in (j + 1)..n {
            let mut v = a[(i, j)];
            for k in 0..j {
                v -= a[(i, k)] * a[(j, k)];
            }
            a[(i, j)] = v / d;
        }
    }
    Ok(())
}

/// Solves `a x = b` in place from the factor of [`cholesky_factor`].
pub fn cholesky_solve(l: &DMatrix<Real>, b: &mut DMatrix<Real>) {
    let n = l.nrows();
    for c in 0..b.ncols() {
        for i in 0..n {
            let mut v = b[(i, c)];
            for k in 0..i {
                v -= l[(i, k)] * b[(k, c)];
            }
            b[(i, c)] = v / l[(i, i)];
        }
        for i in (0..n).rev() {
            let mut v = b[(i, c)];
            for k in (i + 1)..n {
                v -= l[(k, i)] * b[(k, c)];
            }
            b[(i, c)] = v / l[(i, i)];
        }
    }
}

// ---------------------------------------------------------------------------------------------
// Matrix exponential
// ---------------------------------------------------------------------------------------------

/// Largest 1-norms for which the Padé approximants of degree 3, 5, 7, 9, 13 are accurate to
/// double precision (Higham 2005, Table 2.3).
const PADE_THETA: [(usize, Real); 5] = [
    (3, 1.495585217958292e-2),
    (5, 2.539_398_330_063_23e-1),
    (7, 9.504178996162932e-1),
    (9, 2.097847961257068e0),
    (13, 5.371920351148152e0),
];

/// 1-norm up to which [`Expm`] needs no squaring (degree 13 Padé).
pub const EXPM_THETA13: Real = 5.371920351148152e0;

const PADE3: [Real; 4] = [120.0, 60.0, 12.0, 1.0];
const PADE5: [Real; 6] = [30240.0, 15120.0, 3360.0, 420.0, 30.0, 1.0];
const PADE7: [Real; 8] = [17297280.0, 8648640.0, 1995840.0, 277200.0, 25200.0, 1512.0, 56.0, 1.0];
const PADE9: [Real; 10] = [
    17643225600.0,
    8821612800.0,
    2075673600.0,
    302702400.0,
    30270240.0,
    2162160.0,
    110880.0,
    3960.0,
    90.0,
    1.0,
];
const PADE13: [Real; 14] = [
    64764752532480000.0,
    32382376266240000.0,
    7771770303897600.0,
    1187353796428800.0,
    129060195264000.0,
    10559470521600.0,
    670442572800.0,
    33522128640.0,
    1323241920.0,
    40840800.0,
    960960.0,
    16380.0,
    182.0,
    1.0,
];

/// Reusable workspace for the matrix exponential of `n × n` matrices by scaling and squaring
/// with a Padé approximant of degree 3-13 chosen from the 1-norm (Higham 2005).
#[derive(Debug, Clone)]
pub struct Expm {
    n: usize,
    a: DMatrix<Real>,
    a2: DMatrix<Real>,
    a4: DMatrix<Real>,
    a6: DMatrix<Real>,
    u: DMatrix<Real>,
    v: DMatrix<Real>,
    tmp: DMatrix<Real>,
    piv: Vec<usize>,
}

impl Expm {
    /// Workspace for `n × n` matrices.
    pub fn new(n: usize) -> Self {
        let z = || DMatrix::zeros(n, n);
        Expm {
            n,
            a: z(),
            a2: z(),
            a4: z(),
            a6: z(),
            u: z(),
            v: z(),
            tmp: z(),
            piv: vec![0; n],
        }
    }

    /// Size the workspace was made for.
    pub fn dim(&self) -> usize {
        self.n
    }

    /// `out = e^{scale · a}`; `a` and `out` must be `n × n`.
    pub fn compute(
        &mut self,
        a: &DMatrix<Real>,
        scale: Real,
        out: &mut DMatrix<Real>,
    ) -> Result<(), LinalgError> {
        let n = self.n;
        if a.shape() != (n, n) || out.shape() != (n, n) {
            return Err(LinalgError::Dimension);
        }
        if !all_finite(a) || !scale.is_finite() {
            return Err(LinalgError::NonFinite);
        }
        self.a.copy_from(a);
        self.a *= scale;
        let norm = norm1(&self.a);
        let mut squarings = 0u32;
        let degree = match PADE_THETA.iter().find(|(_, th)| norm <= *th) {
            Some((m, _)) => *m,
            None => {
                let s = ceil(log2(norm / EXPM_THETA13)).max(0.0);
                squarings = s as u32;
                self.a *= powi(0.5 as Real, squarings as i32);
                13
            }
        };
        self.a2.gemm(1.0, &self.a, &self.a, 0.0);
        // u := odd part without the leading factor a, v := even part.
        match degree {
            13 => self.pade13_parts(),
            m => self.pade_low_parts(m),
        }
        // u := a · u.
        self.tmp.gemm(1.0, &self.a, &self.u, 0.0);
        core::mem::swap(&mut self.u, &mut self.tmp);
        // Solve (v − u) r = (v + u): tmp := v − u (factored), out := v + u.
        self.tmp.copy_from(&self.v);
        self.tmp -= &self.u;
        out.copy_from(&self.v);
        *out += &self.u;
        lu_factor(&mut self.tmp, &mut self.piv)?;
        lu_solve(&self.tmp, &self.piv, out);
        for _ in 0..squarings {
            self.tmp.gemm(1.0, out, out, 0.0);
            out.copy_from(&self.tmp);
        }
        if all_finite(out) {
            Ok(())
        } else {
            Err(LinalgError::NonFinite)
        }
    }

    fn pade_low_parts(&mut self, m: usize) {
        let b: &[Real] = match m {
            3 => &PADE3,
            5 => &PADE5,
            7 => &PADE7,
            _ => &PADE9,
        };
        // Powers a^(2k) are accumulated in `tmp` (a^2 already in a2), using a4 as scratch.
        self.u.fill(0.0);
        self.v.fill(0.0);
        self.u.fill_diagonal(b[1]);
        self.v.fill_diagonal(b[0]);
        self.tmp.copy_from(&self.a2);
        let mut k = 1;
        while 2 * k < b.len() {
            add_scaled(&mut self.v, b[2 * k], &self.tmp);
            if 2 * k + 1 < b.len() {
                add_scaled(&mut self.u, b[2 * k + 1], &self.tmp);
            }
            k += 1;
            if 2 * k < b.len() {
                self.a4.gemm(1.0, &self.tmp, &self.a2, 0.0);
                core::mem::swap(&mut self.a4, &mut self.tmp);
            }
        }
    }

    fn pade13_parts(&mut self) {
        let b = &PADE13;
        self.a4.gemm(1.0, &self.a2, &self.a2, 0.0);
        self.a6.gemm(1.0, &self.a4, &self.a2, 0.0);
        // u = a6 (b13 a6 + b11 a4 + b9 a2) + b7 a6 + b5 a4 + b3 a2 + b1 I
        self.tmp.copy_from(&self.a6);
        self.tmp *= b[13];
        add_scaled(&mut self.tmp, b[11], &self.a4);
        add_scaled(&mut self.tmp, b[9], &self.a2);
        self.u.gemm(1.0, &self.a6, &self.tmp, 0.0);
        add_scaled(&mut self.u, b[7], &self.a6);
        add_scaled(&mut self.u, b[5], &self.a4);
        add_scaled(&mut self.u, b[3], &self.a2);
        for i in 0..self.n {
            self.u[(i, i)] += b[1];
        }
        // v = a6 (b12 a6 + b10 a4 + b8 a2) + b6 a6 + b4 a4 + b2 a2 + b0 I
        self.tmp.copy_from(&self.a6);
        self.tmp *= b[12];
        add_scaled(&mut self.tmp, b[10], &self.a4);
        add_scaled(&mut self.tmp, b[8], &self.a2);
        self.v.gemm(1.0, &self.a6, &self.tmp, 0.0);
        add_scaled(&mut self.v, b[6], &self.a6);
        add_scaled(&mut self.v, b[4], &self.a4);
        add_scaled(&mut self.v, b[2], &self.a2);
        for i in 0..self.n {
            self.v[(i, i)] += b[0];
        }
    }
}

/// Matrix exponential `e^a` (allocating convenience over [`Expm`]).
pub fn expm(a: &DMatrix<Real>) -> Result<DMatrix<Real>, LinalgError> {
    let n = check_square(a)?;
    let mut out = DMatrix::zeros(n, n);
    Expm::new(n).compute(a, 1.0, &mut out)?;
    Ok(out)
}

// ---------------------------------------------------------------------------------------------
// Sylvester and Lyapunov equations
// ---------------------------------------------------------------------------------------------

/// Solves the Sylvester equation `a x + x b = c` (`a` p×p, `b` q×q, `c` p×q) through its
/// Kronecker form `(I_q ⊗ a + b^T ⊗ I_p) vec x = vec c`: meant for small sizes (p·q up to a few
/// hundred). Fails with `Singular` when `a` and `−b` share an eigenvalue.
pub fn solve_sylvester(
    a: &DMatrix<Real>,
    b: &DMatrix<Real>,
    c: &DMatrix<Real>,
) -> Result<DMatrix<Real>, LinalgError> {
    let p = check_square(a)?;
    let q = check_square(b)?;
    if c.shape() != (p, q) {
        return Err(LinalgError::Dimension);
    }
    let mut kron = DMatrix::zeros(p * q, p * q);
    let mut rhs = DMatrix::from_column_slice(p * q, 1, c.as_slice());
    let mut piv = vec![0; p * q];
    sylvester_into(a, b, &mut kron, &mut piv, &mut rhs)?;
    Ok(DMatrix::from_column_slice(p, q, rhs.as_slice()))
}

/// Kernel of [`solve_sylvester`] on caller-provided buffers: `rhs` holds `vec c` on entry and
/// `vec x` on return.
fn sylvester_into(
    a: &DMatrix<Real>,
    b: &DMatrix<Real>,
    kron: &mut DMatrix<Real>,
    piv: &mut [usize],
    rhs: &mut DMatrix<Real>,
) -> Result<(), LinalgError> {
    let p = a.nrows();
    let q = b.nrows();
    if !all_finite(a) || !all_finite(b) || !all_finite(rhs) {
        return Err(LinalgError::NonFinite);
    }
    kron.fill(0.0);
    for j in 0..q {
        for k in 0..p {
            for i in 0..p {
                kron[(i + j * p, k + j * p)] += a[(i, k)];
            }
        }
        for l in 0..q {
            let blj = b[(l, j)];
            if blj != 0.0 {
                for i in 0..p {
                    kron[(i + j * p, i + l * p)] += blj;
                }
            }
        }
    }
    lu_factor(kron, piv)?;
    lu_solve(kron, piv, rhs);
    if all_finite(rhs) {
        Ok(())
    } else {
        Err(LinalgError::NonFinite)
    }
}

/// Solves the continuous Lyapunov equation `a x + x a^T = q` (scipy's
/// `solve_continuous_lyapunov` convention). For stable `a` and `q = −B B^T`, `x` is the
/// controllability Gramian `∫_0^∞ e^{a t} B B^T e^{a^T t} dt`.
pub fn solve_lyapunov(a: &DMatrix<Real>, q: &DMatrix<Real>) -> Result<DMatrix<Real>, LinalgError> {
    let at = a.transpose();
    let mut x = solve_sylvester(a, &at, q)?;
    symmetrize(&mut x);
    Ok(x)
}

// ---------------------------------------------------------------------------------------------
// Continuous algebraic Riccati equation
// ---------------------------------------------------------------------------------------------

/// Stabilising solution of the CARE `A^T P + P A − P B R^{-1} B^T P + Q = 0`.
#[derive(Debug, Clone, PartialEq)]
pub struct CareSolution {
    /// Symmetric positive semidefinite solution `P` (n×n).
    pub p: DMatrix<Real>,
    /// LQR gain `K = R^{-1} B^T P` (m×n); the optimal feedback is `u = −K x`.
    pub k: DMatrix<Real>,
    /// Real parts of the eigenvalues of `A − B K` (all negative), sorted ascending by
    /// `|real part|` (slowest first); a complex pair appears as two consecutive entries with
    /// the positive imaginary part first.
    pub eig_re: Vec<Real>,
    /// Imaginary parts matching `eig_re`.
    pub eig_im: Vec<Real>,
}

impl CareSolution {
    /// Zero-filled solution for `n` states and `m` inputs (to be filled by
    /// [`CareWorkspace::solve`]).
    pub fn zeros(n: usize, m: usize) -> Self {
        CareSolution {
            p: DMatrix::zeros(n, n),
            k: DMatrix::zeros(m, n),
            eig_re: vec![0.0; n],
            eig_im: vec![0.0; n],
        }
    }
}

/// Maximum number of matrix-sign iterations; with determinant scaling convergence takes
/// 5-15 iterations for well-posed problems.
const SIGN_MAX_ITER: usize = 100;
/// Newton-Kleinman refinement steps after the sign function (each one squares the error).
const NEWTON_KLEINMAN_STEPS: usize = 2;

/// Reusable workspace for the CARE of `n` states and `m` inputs.
///
/// Method: the stabilising solution spans the stable invariant subspace `[I; P]` of the
/// Hamiltonian `H = [[A, −G], [−Q, −A^T]]`, `G = B R^{-1} B^T`. The matrix sign function
/// `S = sign(H)` (Newton iteration `Z ← (Z/c + c Z^{-1})/2` with determinant scaling
/// `c = |det Z|^{1/2n}`) annihilates it: `(S + I)[I; P] = 0`, solved for `P` by least squares.
/// This needs no Schur form and works for unstable and marginal `A` as long as `H` has no
/// imaginary-axis eigenvalue (stabilisable, detectable problems). Newton-Kleinman steps
/// (`(A − G P)^T P⁺ + P⁺ (A − G P) = −(Q + P G P)`) then restore full accuracy.
#[derive(Debug, Clone)]
pub struct CareWorkspace {
    n: usize,
    m: usize,
    rchol: DMatrix<Real>,
    rinv_bt: DMatrix<Real>,
    g: DMatrix<Real>,
    z: DMatrix<Real>,
    zlu: DMatrix<Real>,
    zinv: DMatrix<Real>,
    piv: Vec<usize>,
    acl: DMatrix<Real>,
    nn: DMatrix<Real>,
    nn2: DMatrix<Real>,
    cand: DMatrix<Real>,
    kron: DMatrix<Real>,
    kpiv: Vec<usize>,
    vec_rhs: DMatrix<Real>,
}

impl CareWorkspace {
    /// Workspace for `n` states and `m` inputs.
    pub fn new(n: usize, m: usize) -> Self {
        CareWorkspace {
            n,
            m,
            rchol: DMatrix::zeros(m, m),
            rinv_bt: DMatrix::zeros(m, n),
            g: DMatrix::zeros(n, n),
            z: DMatrix::zeros(2 * n, 2 * n),
            zlu: DMatrix::zeros(2 * n, 2 * n),
            zinv: DMatrix::zeros(2 * n, 2 * n),
            piv: vec![0; 2 * n],
            acl: DMatrix::zeros(n, n),
            nn: DMatrix::zeros(n, n),
            nn2: DMatrix::zeros(n, n),
            cand: DMatrix::zeros(n, n),
            kron: DMatrix::zeros(n * n, n * n),
            kpiv: vec![0; n * n],
            vec_rhs: DMatrix::zeros(n * n, 1),
        }
    }

    /// Solves the CARE for `a` (n×n), `b` (n×m), `q` (n×n symmetric PSD), `r` (m×m symmetric PD)
    /// into `sol` (made by [`CareSolution::zeros`]).
    pub fn solve(
        &mut self,
        a: &DMatrix<Real>,
        b: &DMatrix<Real>,
        q: &DMatrix<Real>,
        r: &DMatrix<Real>,
        sol: &mut CareSolution,
    ) -> Result<(), LinalgError> {
        let (n, m) = (self.n, self.m);
        if a.shape() != (n, n)
            || b.shape() != (n, m)
            || q.shape() != (n, n)
            || r.shape() != (m, m)
            || sol.p.shape() != (n, n)
            || sol.k.shape() != (m, n)
        {
            return Err(LinalgError::Dimension);
        }
        if !(all_finite(a) && all_finite(b) && all_finite(q) && all_finite(r)) {
            return Err(LinalgError::NonFinite);
        }
        // rinv_bt = R^{-1} B^T, G = B R^{-1} B^T.
        self.rchol.copy_from(r);
        cholesky_factor(&mut self.rchol)?;
        b.transpose_to(&mut self.rinv_bt);
        cholesky_solve(&self.rchol, &mut self.rinv_bt);
        self.g.gemm(1.0, b, &self.rinv_bt, 0.0);
        symmetrize(&mut self.g);

        self.sign_of_hamiltonian(a, q)?;
        self.subspace_solution(&mut sol.p)?;
        self.refine(a, b, q, sol)?;
        closed_loop_eigenvalues(&self.acl, &mut sol.eig_re, &mut sol.eig_im)?;
        // A closed-loop pole at rounding level from the imaginary axis is an unreachable
        // marginal mode (P then blows up to ~1/ε), not a stabilising solution.
        let margin = 1e-10 * norm1(&self.acl);
        if sol.eig_re.iter().any(|&re| re.is_nan() || re >= -margin) {
            return Err(LinalgError::NoStabilisingSolution);
        }
        Ok(())
    }

    /// `z := sign(H)`.
    fn sign_of_hamiltonian(&mut self, a: &DMatrix<Real>, q: &DMatrix<Real>) -> Result<(), LinalgError> {
        let n = self.n;
        let n2 = 2 * n;
        for j in 0..n {
            for i in 0..n {
                self.z[(i, j)] = a[(i, j)];
                self.z[(i, j + n)] = -self.g[(i, j)];
                self.z[(i + n, j)] = -q[(i, j)];
                self.z[(i + n, j + n)] = -a[(j, i)];
            }
        }
        let mut scaling = true;
        let mut prev_diff = Real::INFINITY;
        for _ in 0..SIGN_MAX_ITER {
            self.zlu.copy_from(&self.z);
            let log_det = lu_factor(&mut self.zlu, &mut self.piv)
                .map_err(|_| LinalgError::NoStabilisingSolution)?;
            self.zinv.fill(0.0);
            self.zinv.fill_diagonal(1.0);
            lu_solve(&self.zlu, &self.piv, &mut self.zinv);
            // Determinant scaling speeds up the early iterations; near convergence c → 1 and it
            // is switched off to keep the quadratic convergence of the plain Newton iteration.
            let c = if scaling { exp(log_det / n2 as Real) } else { 1.0 };
            let mut diff = 0.0 as Real;
            let mut size = 0.0 as Real;
            for j in 0..n2 {
                let mut cd = 0.0;
                let mut cs = 0.0;
                for i in 0..n2 {
                    let old = self.z[(i, j)];
                    let new = 0.5 * (old / c + c * self.zinv[(i, j)]);
                    cd += fabs(new - old);
                    cs += fabs(new);
                    self.z[(i, j)] = new;
                }
                diff = diff.max(cd);
                size = size.max(cs);
            }
            if !diff.is_finite() {
                return Err(LinalgError::NoStabilisingSolution);
            }
            if diff <= 1e-13 * size {
                return Ok(());
            }
            // Ill-conditioned sign functions (closed-loop poles near the imaginary axis, e.g.
            // a nearly unreachable marginal mode) stall at a relative change of κ·ε: stop when
            // the unscaled iteration no longer improves; Newton-Kleinman polishes P afterwards.
            if !scaling && diff >= prev_diff && diff <= 1e-6 * size {
                return Ok(());
            }
            if diff <= 1e-2 * size {
                scaling = false;
            }
            prev_diff = diff;
        }
        Err(LinalgError::NoConvergence)
    }

    /// Solves `[S12; S22 + I] P = −[S11 + I; S21]` in the least-squares sense.
    fn subspace_solution(&mut self, p: &mut DMatrix<Real>) -> Result<(), LinalgError> {
        let n = self.n;
        let mut lhs = DMatrix::zeros(2 * n, n);
        let mut rhs = DMatrix::zeros(2 * n, n);
        for j in 0..n {
            for i in 0..2 * n {
                lhs[(i, j)] = self.z[(i, j + n)];
                rhs[(i, j)] = -self.z[(i, j)];
            }
            lhs[(j + n, j)] += 1.0;
            rhs[(j, j)] -= 1.0;
        }
        let qr = lhs.qr();
        let rr = qr.r();
        let scale = rr.diagonal().amax();
        if scale.is_nan() || scale <= 0.0 || rr.diagonal().iter().any(|d| fabs(*d) <= 1e-13 * scale) {
            return Err(LinalgError::NoStabilisingSolution);
        }
        let qtb = qr.q().tr_mul(&rhs);
        let sol = rr
            .solve_upper_triangular(&qtb)
            .ok_or(LinalgError::NoStabilisingSolution)?;
        p.copy_from(&sol);
        symmetrize(p);
        if all_finite(p) {
            Ok(())
        } else {
            Err(LinalgError::NoStabilisingSolution)
        }
    }

    /// Newton-Kleinman refinement of `sol.p`; leaves `sol.k` and `self.acl = A − B K` consistent
    /// with the returned `P`, and checks the final residual.
    fn refine(
        &mut self,
        a: &DMatrix<Real>,
        b: &DMatrix<Real>,
        q: &DMatrix<Real>,
        sol: &mut CareSolution,
    ) -> Result<(), LinalgError> {
        let mut best_res = care_residual(a, q, &self.g, &sol.p, &mut self.nn, &mut self.nn2);
        let residual_scale = |p: &DMatrix<Real>, g: &DMatrix<Real>| {
            let np = norm1(p);
            norm1(q) + 2.0 * norm1(a) * np + norm1(g) * np * np
        };
        for _ in 0..NEWTON_KLEINMAN_STEPS {
            // Stop at rounding level (the first step usually gets there).
            if best_res <= 16.0 * Real::EPSILON * residual_scale(&sol.p, &self.g) {
                break;
            }
            self.gain_and_closed_loop(a, b, &sol.p, &mut sol.k);
            // rhs = −(Q + K^T R K) = −(Q + P G P)
            self.nn.gemm(1.0, &sol.p, &self.g, 0.0);
            self.nn2.copy_from(q);
            self.nn2.gemm(1.0, &self.nn, &sol.p, 1.0);
            for (dst, src) in self.vec_rhs.iter_mut().zip(self.nn2.iter()) {
                *dst = -src;
            }
            // acl^T X + X acl = rhs: Sylvester with a = acl^T, b = acl.
            self.acl.transpose_to(&mut self.nn);
            if sylvester_into(&self.nn, &self.acl, &mut self.kron, &mut self.kpiv, &mut self.vec_rhs)
                .is_err()
            {
                break;
            }
            self.cand.copy_from_slice(self.vec_rhs.as_slice());
            symmetrize(&mut self.cand);
            let res = care_residual(a, q, &self.g, &self.cand, &mut self.nn, &mut self.nn2);
            if res < best_res {
                best_res = res;
                sol.p.copy_from(&self.cand);
            } else {
                break;
            }
        }
        self.gain_and_closed_loop(a, b, &sol.p, &mut sol.k);
        if !(all_finite(&sol.p) && all_finite(&sol.k)) {
            return Err(LinalgError::NonFinite);
        }
        // A wrong invariant subspace (imaginary-axis Hamiltonian eigenvalues) shows as a large
        // residual relative to the size of the terms of the equation.
        if best_res <= 1e-8 * residual_scale(&sol.p, &self.g) {
            Ok(())
        } else {
            Err(LinalgError::NoStabilisingSolution)
        }
    }

    fn gain_and_closed_loop(&mut self, a: &DMatrix<Real>, b: &DMatrix<Real>, p: &DMatrix<Real>, k: &mut DMatrix<Real>) {
        k.gemm(1.0, &self.rinv_bt, p, 0.0);
        self.acl.copy_from(a);
        self.acl.gemm(-1.0, b, k, 1.0);
    }
}

/// 1-norm of the CARE residual `A^T P + P A − P G P + Q` (`s1`, `s2`: n×n scratch).
fn care_residual(
    a: &DMatrix<Real>,
    q: &DMatrix<Real>,
    g: &DMatrix<Real>,
    p: &DMatrix<Real>,
    s1: &mut DMatrix<Real>,
    s2: &mut DMatrix<Real>,
) -> Real {
    s1.gemm(1.0, p, a, 0.0);
    s1.gemm_tr(1.0, a, p, 1.0);
    *s1 += q;
    s2.gemm(1.0, p, g, 0.0);
    s1.gemm(-1.0, s2, p, 1.0);
    let r = norm1(s1);
    if r.is_finite() {
        r
    } else {
        Real::INFINITY
    }
}

/// Eigenvalues of `a` (real Schur form), sorted slowest first (ascending `|Re|`), complex pairs
/// adjacent with the positive imaginary part first.
pub fn closed_loop_eigenvalues(
    a: &DMatrix<Real>,
    re: &mut [Real],
    im: &mut [Real],
) -> Result<(), LinalgError> {
    let n = check_square(a)?;
    if re.len() != n || im.len() != n {
        return Err(LinalgError::Dimension);
    }
    let schur = nalgebra::linalg::Schur::try_new(a.clone(), Real::EPSILON, 10_000)
        .ok_or(LinalgError::NoConvergence)?;
    let ev = schur.complex_eigenvalues();
    let mut v: Vec<(Real, Real)> = ev.iter().map(|c| (c.re, c.im)).collect();
    // Exact conjugate symmetry: pair each eigenvalue of positive imaginary part with its mate.
    v.sort_by(|x, y| {
        fabs(x.0)
            .partial_cmp(&fabs(y.0))
            .unwrap_or(core::cmp::Ordering::Equal)
            .then(y.1.partial_cmp(&x.1).unwrap_or(core::cmp::Ordering::Equal))
    });
    let mut i = 0;
    while i < n {
        if v[i].1 != 0.0 && i + 1 < n {
            let mre = 0.5 * (v[i].0 + v[i + 1].0);
            let mim = 0.5 * (fabs(v[i].1) + fabs(v[i + 1].1));
            re[i] = mre;
            im[i] = mim;
            re[i + 1] = mre;
            im[i + 1] = -mim;
            i += 2;
        } else {
            re[i] = v[i].0;
            im[i] = v[i].1;
            i += 1;
        }
    }
    if re.iter().chain(im.iter()).all(|x| x.is_finite()) {
        Ok(())
    } else {
        Err(LinalgError::NonFinite)
    }
}

/// Solves the CARE (allocating convenience over [`CareWorkspace`]).
pub fn care(
    a: &DMatrix<Real>,
    b: &DMatrix<Real>,
    q: &DMatrix<Real>,
    r: &DMatrix<Real>,
) -> Result<CareSolution, LinalgError> {
    let (n, m) = (a.nrows(), b.ncols());
    let mut sol = CareSolution::zeros(n, m);
    CareWorkspace::new(n, m).solve(a, b, q, r, &mut sol)?;
    Ok(sol)
}

// ---------------------------------------------------------------------------------------------
// Horizon integral
// ---------------------------------------------------------------------------------------------

/// Reusable workspace for the exact horizon integral of docs/theory.md,
/// `I(T) = ∫_0^T E(τ)^T W E(τ) dτ` with `E(τ) = e^{M τ}` (`M`, `W` d×d, `W` symmetric).
///
/// Van Loan's block exponential `expm([[−M^T, W], [0, M]] h) = [[F11, F12], [0, E(h)]]`,
/// `I(h) = E(h)^T F12`, is taken on the sub-interval `h = T/2^k` with `k` the smallest making the
/// block's 1-norm at most θ13 (so the degree-13 Padé approximant needs no squaring and the
/// `e^{−M^T h}` block is harmless), followed by `k` interval doublings
/// `I(2h) = I(h) + E(h)^T I(h) E(h)`, `E(2h) = E(h)^2`. Valid for any `M` (stable, marginal,
/// unstable); only a true overflow of `I(T)` is reported (as `NonFinite`).
///
/// The Padé approximant is evaluated blockwise on d×d blocks: every polynomial `p` of the
/// block-triangular matrix `V` has the (1,1) block `p(−M^T h) = ±p(M h)^T` (even/odd `p`), so
/// each product costs three d×d products instead of eight, and the (1,1) block is never formed.
/// With `p(V)` = `N` (numerator) and `D` (denominator), `E(h) = D22^{-1} N22` and, because
/// polynomials of `M` commute, `I(h) = E^T D11^{-1} (N12 − D12 E) = D22^{-T} (N12 − D12 E)`: one
/// d×d LU serves both.
#[derive(Debug, Clone)]
pub struct HorizonIntegral {
    d: usize,
    x: DMatrix<Real>,
    y: DMatrix<Real>,
    d2: DMatrix<Real>,
    u2: DMatrix<Real>,
    d4: DMatrix<Real>,
    u4: DMatrix<Real>,
    d6: DMatrix<Real>,
    u6: DMatrix<Real>,
    td: DMatrix<Real>,
    tu: DMatrix<Real>,
    wd: DMatrix<Real>,
    wu: DMatrix<Real>,
    dn: DMatrix<Real>,
    un: DMatrix<Real>,
    trans: DMatrix<Real>,
    piv: Vec<usize>,
    e: DMatrix<Real>,
    i: DMatrix<Real>,
    doublings: u32,
}

/// Product of two elements `[[σ A^T, Au], [0, A]]`, `[[·, Bu], [0, B]]` of the Van Loan block
/// algebra: `(out, out_u) = (A B, σ A^T Bu + Au B)`.
#[allow(clippy::too_many_arguments)]
fn van_loan_mul(
    sign: Real,
    a: &DMatrix<Real>,
    au: &DMatrix<Real>,
    b: &DMatrix<Real>,
    bu: &DMatrix<Real>,
    out: &mut DMatrix<Real>,
    out_u: &mut DMatrix<Real>,
    trans: &mut DMatrix<Real>,
) {
    out.gemm(1.0, a, b, 0.0);
    a.transpose_to(trans);
    out_u.gemm(sign, trans, bu, 0.0);
    out_u.gemm(1.0, au, b, 1.0);
}

impl HorizonIntegral {
    /// Workspace for `d × d` matrices `M`, `W`.
    pub fn new(d: usize) -> Self {
        let z = || DMatrix::zeros(d, d);
        HorizonIntegral {
            d,
            x: z(),
            y: z(),
            d2: z(),
            u2: z(),
            d4: z(),
            u4: z(),
            d6: z(),
            u6: z(),
            td: z(),
            tu: z(),
            wd: z(),
            wu: z(),
            dn: z(),
            un: z(),
            trans: z(),
            piv: vec![0; d],
            e: z(),
            i: z(),
            doublings: 0,
        }
    }

    /// Computes `I(T)` and `E(T)` for `T = horizon ≥ 0` (seconds, or whatever unit `M` is per).
    pub fn compute(&mut self, m: &DMatrix<Real>, w: &DMatrix<Real>, horizon: Real) -> Result<(), LinalgError> {
        let d = self.d;
        if m.shape() != (d, d) || w.shape() != (d, d) {
            return Err(LinalgError::Dimension);
        }
        if !(horizon.is_finite() && horizon >= 0.0 && all_finite(m) && all_finite(w)) {
            return Err(LinalgError::NonFinite);
        }
        // Scale W to the size of M so that W does not dictate the sub-interval; I is linear in W.
        let norm_m = norm1(m);
        let norm_w = norm1(w);
        let w_scale = if norm_w > 0.0 {
            (if norm_m > 0.0 { norm_m } else { 1.0 }) / norm_w
        } else {
            1.0
        };
        // 1-norm of the Van Loan matrix [[−M^T, sW], [0, M]]: max over its columns.
        let norm_rows_m = m.row_iter().map(|r| r.iter().map(|v| fabs(*v)).sum::<Real>()).fold(0.0, Real::max);
        let norm_vl = norm_rows_m.max(w_scale * norm_w + norm_m) * horizon;
        let k = if norm_vl > EXPM_THETA13 {
            ceil(log2(norm_vl / EXPM_THETA13)) as u32
        } else {
            0
        };
        if k > 1000 {
            return Err(LinalgError::NonFinite);
        }
        self.doublings = k;
        let h = horizon * powi(0.5 as Real, k as i32);
        self.x.copy_from(m);
        self.x *= h;
        self.y.copy_from(w);
        self.y *= w_scale * h;
        self.pade13_blocks();
        // E(h) = D22^{-1} N22, I(h) = D22^{-T} (N12 − D12 E) / s.
        lu_factor(&mut self.td, &mut self.piv)?;
        self.e.copy_from(&self.wd);
        lu_solve(&self.td, &self.piv, &mut self.e);
        self.i.copy_from(&self.wu);
        self.i.gemm(-1.0, &self.tu, &self.e, 1.0);
        lu_solve_transposed(&self.td, &self.piv, &mut self.i);
        self.i *= 1.0 / w_scale;
        symmetrize(&mut self.i);
        for _ in 0..k {
            self.td.gemm(1.0, &self.i, &self.e, 0.0);
            self.e.transpose_to(&mut self.trans);
            self.i.gemm(1.0, &self.trans, &self.td, 1.0);
            symmetrize(&mut self.i);
            self.td.gemm(1.0, &self.e, &self.e, 0.0);
            core::mem::swap(&mut self.e, &mut self.td);
        }
        if all_finite(&self.i) && all_finite(&self.e) {
            Ok(())
        } else {
            Err(LinalgError::NonFinite)
        }
    }

    /// Degree-13 Padé parts of `V = [[−X^T, Y], [0, X]]` on blocks: on return `(wd, wu)` hold
    /// the numerator's (2,2) and (1,2) blocks and `(td, tu)` the denominator's.
    fn pade13_blocks(&mut self) {
        let b = &PADE13;
        let s = self;
        // V is odd (σ = −1), its even powers have σ = +1.
        van_loan_mul(-1.0, &s.x, &s.y, &s.x, &s.y, &mut s.d2, &mut s.u2, &mut s.trans);
        van_loan_mul(1.0, &s.d2, &s.u2, &s.d2, &s.u2, &mut s.d4, &mut s.u4, &mut s.trans);
        van_loan_mul(1.0, &s.d4, &s.u4, &s.d2, &s.u2, &mut s.d6, &mut s.u6, &mut s.trans);
        // Odd part: U = V [V6 (b13 V6 + b11 V4 + b9 V2) + b7 V6 + b5 V4 + b3 V2 + b1 I].
        s.combine(b[13], b[11], b[9]);
        van_loan_mul(1.0, &s.d6, &s.u6, &s.td, &s.tu, &mut s.wd, &mut s.wu, &mut s.trans);
        s.add_even(b[7], b[5], b[3], b[1]);
        van_loan_mul(-1.0, &s.x, &s.y, &s.wd, &s.wu, &mut s.dn, &mut s.un, &mut s.trans);
        // Even part: V6 (b12 V6 + b10 V4 + b8 V2) + b6 V6 + b4 V4 + b2 V2 + b0 I.
        s.combine(b[12], b[10], b[8]);
        van_loan_mul(1.0, &s.d6, &s.u6, &s.td, &s.tu, &mut s.wd, &mut s.wu, &mut s.trans);
        s.add_even(b[6], b[4], b[2], b[0]);
        // Numerator (V + U) into (wd, wu), denominator (V − U) into (td, tu).
        s.td.copy_from(&s.wd);
        s.td -= &s.dn;
        s.tu.copy_from(&s.wu);
        s.tu -= &s.un;
        s.wd += &s.dn;
        s.wu += &s.un;
    }

    /// `(td, tu) := c6 V6 + c4 V4 + c2 V2`.
    fn combine(&mut self, c6: Real, c4: Real, c2: Real) {
        self.td.copy_from(&self.d6);
        self.td *= c6;
        add_scaled(&mut self.td, c4, &self.d4);
        add_scaled(&mut self.td, c2, &self.d2);
        self.tu.copy_from(&self.u6);
        self.tu *= c6;
        add_scaled(&mut self.tu, c4, &self.u4);
        add_scaled(&mut self.tu, c2, &self.u2);
    }

    /// `(wd, wu) += c6 V6 + c4 V4 + c2 V2 + c0 I`.
    fn add_even(&mut self, c6: Real, c4: Real, c2: Real, c0: Real) {
        add_scaled(&mut self.wd, c6, &self.d6);
        add_scaled(&mut self.wd, c4, &self.d4);
        add_scaled(&mut self.wd, c2, &self.d2);
        for i in 0..self.d {
            self.wd[(i, i)] += c0;
        }
        add_scaled(&mut self.wu, c6, &self.u6);
        add_scaled(&mut self.wu, c4, &self.u4);
        add_scaled(&mut self.wu, c2, &self.u2);
    }

    /// `I(T)` of the last [`compute`](Self::compute).
    pub fn integral(&self) -> &DMatrix<Real> {
        &self.i
    }

    /// `E(T) = e^{M T}` of the last [`compute`](Self::compute).
    pub fn transition(&self) -> &DMatrix<Real> {
        &self.e
    }

    /// Number of interval doublings the last computation used.
    pub fn doublings(&self) -> u32 {
        self.doublings
    }
}

/// `(I(T), E(T))` of [`HorizonIntegral`] (allocating convenience).
pub fn horizon_integral(
    m: &DMatrix<Real>,
    w: &DMatrix<Real>,
    horizon: Real,
) -> Result<(DMatrix<Real>, DMatrix<Real>), LinalgError> {
    let d = check_square(m)?;
    let mut hi = HorizonIntegral::new(d);
    hi.compute(m, w, horizon)?;
    Ok((hi.i, hi.e))
}

#[cfg(test)]
pub(crate) mod testutil {
    //! Helpers shared by the tests of linalg, kautz and mpc.
    use crate::math::real::Real;
    use nalgebra::DMatrix;
    use rand::Rng;
    use rand_chacha::ChaCha8Rng;

    /// Gauss-Legendre nodes and weights on [−1, 1] (Newton on the Legendre recurrence).
    pub fn gauss_legendre(n: usize) -> (Vec<Real>, Vec<Real>) {
        let mut x = vec![0.0; n];
        let mut w = vec![0.0; n];
        for i in 0..n {
            let mut z = (crate::math::real::consts::PI * (i as Real + 0.75) / (n as Real + 0.5)).cos();
            for _ in 0..100 {
                let (mut p0, mut p1) = (1.0, z);
                for k in 2..=n {
                    let p2 = ((2 * k - 1) as Real * z * p1 - (k - 1) as Real * p0) / k as Real;
                    p0 = p1;
                    p1 = p2;
                }
                let dp = n as Real * (z * p1 - p0) / (z * z - 1.0);
                let dz = p1 / dp;
                z -= dz;
                if dz.abs() < 1e-16 {
                    let (mut q0, mut q1) = (1.0, z);
                    for k in 2..=n {
                        let q2 = ((2 * k - 1) as Real * z * q1 - (k - 1) as Real * q0) / k as Real;
                        q0 = q1;
                        q1 = q2;
                    }
                    let dq = n as Real * (z * q1 - q0) / (z * z - 1.0);
                    x[i] = z;
                    w[i] = 2.0 / ((1.0 - z * z) * dq * dq);
                    break;
                }
            }
        }
        (x, w)
    }

    /// Composite Gauss-Legendre rule on `[a, b]` with `panels` panels of `order` nodes.
    pub fn composite_rule(a: Real, b: Real, panels: usize, order: usize) -> Vec<(Real, Real)> {
        let (x, w) = gauss_legendre(order);
        let h = (b - a) / panels as Real;
        let mut out = Vec::with_capacity(panels * order);
        for p in 0..panels {
            let c = a + (p as Real + 0.5) * h;
            for (xi, wi) in x.iter().zip(w.iter()) {
                out.push((c + 0.5 * h * xi, 0.5 * h * wi));
            }
        }
        out
    }

    pub fn random_matrix(rng: &mut ChaCha8Rng, r: usize, c: usize) -> DMatrix<Real> {
        DMatrix::from_fn(r, c, |_, _| rng.gen_range(-1.0..1.0))
    }

    /// Random symmetric positive definite matrix with eigenvalues roughly in [0.1, 2].
    pub fn random_spd(rng: &mut ChaCha8Rng, n: usize) -> DMatrix<Real> {
        let x = random_matrix(rng, n, n);
        let mut s = &x * x.transpose() * (1.0 / n as Real);
        for i in 0..n {
            s[(i, i)] += 0.1;
        }
        s
    }

    pub fn rel_diff(a: &DMatrix<Real>, b: &DMatrix<Real>) -> Real {
        (a - b).norm() / b.norm()
    }
}

#[cfg(test)]
mod tests {
    use super::testutil::*;
    use super::*;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    #[test]
    fn lu_and_cholesky_solve_random_systems() {
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        for n in 1..12 {
            let a = random_matrix(&mut rng, n, n);
            let x = random_matrix(&mut rng, n, 3);
            let b = &a * &x;
            let mut lu = a.clone();
            let mut piv = vec![0; n];
            let log_det = lu_factor(&mut lu, &mut piv).unwrap();
            let mut sol = b.clone();
            lu_solve(&lu, &piv, &mut sol);
            assert!(rel_diff(&sol, &x) < 1e-9, "n={n}");
            assert!((log_det - a.determinant().abs().ln()).abs() < 1e-9);
            let bt = a.transpose() * &x;
            let mut sol_t = bt.clone();
            lu_solve_transposed(&lu, &piv, &mut sol_t);
            assert!(rel_diff(&sol_t, &x) < 1e-9, "transposed n={n}");

            let s = random_spd(&mut rng, n);
            let b = &s * &x;
            let mut l = s.clone();
            cholesky_factor(&mut l).unwrap();
            let mut sol = b.clone();
            cholesky_solve(&l, &mut sol);
            assert!(rel_diff(&sol, &x) < 1e-9);
        }
        let mut sing = DMatrix::from_row_slice(2, 2, &[1.0, 2.0, 2.0, 4.0]);
        assert_eq!(lu_factor(&mut sing, &mut [0, 0]), Err(LinalgError::Singular));
        let mut indef = DMatrix::from_row_slice(2, 2, &[1.0, 2.0, 2.0, 1.0]);
        assert_eq!(cholesky_factor(&mut indef), Err(LinalgError::NotPositiveDefinite));
    }

    #[test]
    fn expm_matches_closed_forms() {
        // Rotation generator: e^{[[0,−w],[w,0]] t} is a rotation by w t (norm range covers every
        // Padé degree and the squaring branch).
        for &wt in &[1e-4, 0.1, 0.5, 1.5, 3.0, 20.0, 300.0] {
            let a = DMatrix::from_row_slice(2, 2, &[0.0, -wt, wt, 0.0]);
            let e = expm(&a).unwrap();
            let r = DMatrix::from_row_slice(2, 2, &[wt.cos(), -wt.sin(), wt.sin(), wt.cos()]);
            assert!((&e - &r).amax() < 1e-13 * (1.0 + wt), "wt={wt}");
        }
        // Nilpotent Jordan block: e^{J} = I + J + J^2/2.
        let j = DMatrix::from_row_slice(3, 3, &[0.0, 2.0, 0.0, 0.0, 0.0, 3.0, 0.0, 0.0, 0.0]);
        let expect = DMatrix::identity(3, 3) + &j + &j * &j * 0.5;
        assert!((expm(&j).unwrap() - expect).amax() < 1e-14);
        // Diagonalisable: V e^D V^{-1}.
        let mut rng = ChaCha8Rng::seed_from_u64(2);
        for n in [3, 6, 9] {
            let v = random_matrix(&mut rng, n, n) + DMatrix::identity(n, n) * 2.0;
            let d: Vec<Real> = (0..n).map(|_| rng.gen_range(-4.0..2.0)).collect();
            let a = &v * DMatrix::from_diagonal(&DVector::from_column_slice(&d)) * v.clone().try_inverse().unwrap();
            let ed = DMatrix::from_diagonal(&DVector::from_iterator(n, d.iter().map(|x| x.exp())));
            let expect = &v * ed * v.clone().try_inverse().unwrap();
            assert!(rel_diff(&expm(&a).unwrap(), &expect) < 1e-11, "n={n}");
        }
    }

    #[test]
    fn expm_agrees_with_nalgebra_and_inverts() {
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        for &scale in &[0.01, 0.3, 1.0, 3.0, 10.0] {
            let a = random_matrix(&mut rng, 7, 7) * scale;
            let e = expm(&a).unwrap();
            assert!(rel_diff(&e, &a.clone().exp()) < 1e-11, "scale={scale}");
            let em = expm(&(-&a)).unwrap();
            let id = DMatrix::<Real>::identity(7, 7);
            assert!((&e * &em - &id).amax() < 1e-10 * e.norm() * em.norm());
        }
        let mut bad = DMatrix::zeros(2, 2);
        bad[(0, 1)] = Real::NAN;
        assert_eq!(expm(&bad), Err(LinalgError::NonFinite));
    }

    #[test]
    fn sylvester_and_lyapunov_residuals() {
        let mut rng = ChaCha8Rng::seed_from_u64(4);
        for (p, q) in [(1, 1), (2, 3), (4, 4), (6, 2)] {
            let a = random_matrix(&mut rng, p, p) - DMatrix::identity(p, p) * 3.0;
            let b = random_matrix(&mut rng, q, q) - DMatrix::identity(q, q) * 3.0;
            let c = random_matrix(&mut rng, p, q);
            let x = solve_sylvester(&a, &b, &c).unwrap();
            assert!((&a * &x + &x * &b - &c).amax() < 1e-12);
        }
        // Gramian of a scalar system: a x + x a = −b² ⇒ x = b²/(−2a).
        let x = solve_lyapunov(&DMatrix::from_element(1, 1, -0.5), &DMatrix::from_element(1, 1, -4.0)).unwrap();
        assert!((x[(0, 0)] - 4.0).abs() < 1e-14);
        // a and −b sharing an eigenvalue has no unique solution.
        let z = DMatrix::zeros(1, 1);
        assert_eq!(solve_sylvester(&z, &z, &z), Err(LinalgError::Singular));
    }

    #[test]
    fn care_closed_forms() {
        // Scalar: 2 a p − b² p²/r + q = 0 ⇒ p = r (a + sqrt(a² + b² q / r)) / b², stable, marginal
        // and unstable plants.
        for &(a, b, q, r) in &[(-1.0, 1.0, 1.0, 1.0), (0.0, 2.0, 3.0, 0.5), (2.0, 0.7, 1.0, 4.0)] {
            let sol = care(
                &DMatrix::from_element(1, 1, a),
                &DMatrix::from_element(1, 1, b),
                &DMatrix::from_element(1, 1, q),
                &DMatrix::from_element(1, 1, r),
            )
            .unwrap();
            let p = r * (a + (a * a + b * b * q / r).sqrt()) / (b * b);
            assert!((sol.p[(0, 0)] - p).abs() < 1e-12 * p);
            assert!((sol.k[(0, 0)] - b * p / r).abs() < 1e-12 * p);
            assert!((sol.eig_re[0] + (a * a + b * b * q / r).sqrt()).abs() < 1e-12 * p);
        }
        // Double integrator, Q = I, R = 1: P = [[√3, 1], [1, √3]], K = [1, √3], poles
        // −√3/2 ± j/2.
        let a = DMatrix::from_row_slice(2, 2, &[0.0, 1.0, 0.0, 0.0]);
        let b = DMatrix::from_row_slice(2, 1, &[0.0, 1.0]);
        let sol = care(&a, &b, &DMatrix::identity(2, 2), &DMatrix::identity(1, 1)).unwrap();
        let s3 = (3 as Real).sqrt();
        let p = DMatrix::from_row_slice(2, 2, &[s3, 1.0, 1.0, s3]);
        assert!((&sol.p - p).amax() < 1e-13);
        assert!((sol.k[(0, 0)] - 1.0).abs() < 1e-13 && (sol.k[(0, 1)] - s3).abs() < 1e-13);
        assert!((sol.eig_re[0] + s3 / 2.0).abs() < 1e-13 && (sol.eig_im[0] - 0.5).abs() < 1e-13);
        assert!((sol.eig_re[1] + s3 / 2.0).abs() < 1e-13 && (sol.eig_im[1] + 0.5).abs() < 1e-13);
    }

    #[test]
    fn care_random_residual_and_stability() {
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        for trial in 0..60 {
            let n = 2 + trial % 8;
            let m = 1 + trial % 3;
            // Shifts from stable to strongly unstable.
            let shift = [-2.0, 0.0, 1.0, 3.0][trial % 4];
            let a = random_matrix(&mut rng, n, n) * 2.0 + DMatrix::identity(n, n) * shift;
            let b = random_matrix(&mut rng, n, m);
            let q = random_spd(&mut rng, n);
            let r = random_spd(&mut rng, m);
            let sol = care(&a, &b, &q, &r).unwrap();
            let res = a.transpose() * &sol.p + &sol.p * &a
                - &sol.p * &b * r.clone().try_inverse().unwrap() * b.transpose() * &sol.p
                + &q;
            // Backward error: relative to the entry-wise magnitudes of the equation's terms
            // (P reaches 1e8 for the unstable single-input cases).
            let g = &b * r.clone().try_inverse().unwrap() * b.transpose();
            let (aa, pa, ga, qa) = (a.abs(), sol.p.abs(), g.abs(), q.abs());
            let scale = (aa.transpose() * &pa + &pa * &aa + &pa * &ga * &pa + qa).amax();
            assert!(res.amax() < 1e-13 * scale, "trial {trial}: {}", res.amax() / scale);
            let acl = &a - &b * &sol.k;
            let ev = acl.complex_eigenvalues();
            assert!(ev.iter().all(|e| e.re < 0.0));
            // The reported eigenvalues are those of A − B K.
            let mut ours: Vec<Real> = sol.eig_re.clone();
            let mut theirs: Vec<Real> = ev.iter().map(|e| e.re).collect();
            ours.sort_by(|x, y| x.partial_cmp(y).unwrap());
            theirs.sort_by(|x, y| x.partial_cmp(y).unwrap());
            for (o, t) in ours.iter().zip(theirs.iter()) {
                assert!((o - t).abs() < 1e-7 * (1.0 + t.abs()));
            }
            assert!(sol.p.symmetric_eigenvalues().iter().all(|&e| e > 0.0));
        }
    }

    #[test]
    fn care_rejects_unstabilisable_and_non_finite() {
        // Unstable mode not reachable by B.
        let a = DMatrix::from_row_slice(2, 2, &[1.0, 0.0, 0.0, -1.0]);
        let b = DMatrix::from_row_slice(2, 1, &[0.0, 1.0]);
        let q = DMatrix::identity(2, 2);
        let r = DMatrix::identity(1, 1);
        assert!(care(&a, &b, &q, &r).is_err());
        let mut an = a.clone();
        an[(0, 0)] = Real::INFINITY;
        assert_eq!(care(&an, &b, &q, &r), Err(LinalgError::NonFinite));
    }

    #[test]
    fn horizon_integral_closed_forms_long_horizons() {
        // Scalar unstable: ∫ e^{2λτ} w dτ = w (e^{2λT} − 1)/(2λ), up to e^{200}.
        for &(lam, t) in &[(1.0, 100.0), (-0.5, 100.0), (0.3, 2.0), (0.0, 100.0)] {
            let (i, e) = horizon_integral(&DMatrix::from_element(1, 1, lam), &DMatrix::from_element(1, 1, 2.0), t).unwrap();
            let expect = if lam == 0.0 { 2.0 * t } else { 2.0 * ((2.0 * lam * t).exp() - 1.0) / (2.0 * lam) };
            assert!((i[(0, 0)] - expect).abs() < 1e-12 * expect, "lam={lam} T={t}");
            assert!((e[(0, 0)] - (lam * t).exp()).abs() < 1e-12 * (lam * t).exp());
        }
        // Marginal Jordan block: E = [[1, τ], [0, 1]], W = I ⇒ I = [[T, T²/2], [T²/2, T³/3 + T]].
        let m = DMatrix::from_row_slice(2, 2, &[0.0, 1.0, 0.0, 0.0]);
        for &t in &[0.01, 2.0, 100.0] {
            let (i, _) = horizon_integral(&m, &DMatrix::identity(2, 2), t).unwrap();
            let expect = DMatrix::from_row_slice(2, 2, &[t, t * t / 2.0, t * t / 2.0, t * t * t / 3.0 + t]);
            assert!(rel_diff(&i, &expect) < 1e-13, "T={t}");
        }
    }

    #[test]
    fn horizon_integral_matches_lyapunov_and_quadrature() {
        let mut rng = ChaCha8Rng::seed_from_u64(6);
        for d in [2, 5, 8] {
            // Stable M: I = S − E^T S E with M^T S + S M + W = 0.
            let m = random_matrix(&mut rng, d, d) * 2.0 - DMatrix::identity(d, d) * 2.5;
            let w = random_spd(&mut rng, d);
            for &t in &[0.5, 5.0, 100.0] {
                let (i, e) = horizon_integral(&m, &w, t).unwrap();
                let s = solve_lyapunov(&m.transpose(), &(-&w)).unwrap();
                let expect = &s - e.transpose() * &s * &e;
                assert!(rel_diff(&i, &expect) < 1e-11, "d={d} T={t}: {}", rel_diff(&i, &expect));
            }
            // Any M, against composite Gauss-Legendre quadrature of e^{M^T τ} W e^{M τ}.
            let m = random_matrix(&mut rng, d, d);
            let t = 3.0;
            let mut quad = DMatrix::zeros(d, d);
            for (tau, wt) in composite_rule(0.0, t, 40, 10) {
                let e = (&m * tau).exp();
                quad += e.transpose() * &w * &e * wt;
            }
            let (i, _) = horizon_integral(&m, &w, t).unwrap();
            assert!(rel_diff(&i, &quad) < 1e-11, "d={d}: {}", rel_diff(&i, &quad));
        }
        // Overflow is reported, not returned as inf/NaN.
        let big = DMatrix::from_element(1, 1, 10.0);
        assert_eq!(horizon_integral(&big, &DMatrix::identity(1, 1), 100.0).unwrap_err(), LinalgError::NonFinite);
    }
}
