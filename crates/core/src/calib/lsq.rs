//! Fixed-size least squares of the calibration fits (no allocation, any `P`).

use crate::math::real::{Real, JACOBI_TOL, RANK_TOL, ZERO_COLUMN};
use nalgebra::{SMatrix, SVector};

use crate::math::fmath::fabs;

// ---------------------------------------------------------------------------------------------
// Small linear-algebra helpers (fixed size, no allocation, any P)
// ---------------------------------------------------------------------------------------------

/// Square-root information form of a (exponentially weighted) linear least-squares problem
/// `min Σ w_i (y_i − h_iᵀ x)²`: upper-triangular `R` and `z` with `RᵀR = Σ w h hᵀ`, `Rᵀz = Σ w h y`,
/// updated row by row with Givens rotations. This is QR least squares without storing the rows, so
/// the condition number is that of the regression matrix itself, not its square.
#[derive(Clone, Copy, Debug)]
pub(super) struct SqrtInfo<const P: usize> {
    pub(super) r: SMatrix<Real, P, P>,
    pub(super) z: SVector<Real, P>,
    /// Weighted residual sum of squares at the least-squares solution.
    pub(super) rss: Real,
    /// Sum of weights (the effective sample count).
    pub(super) weight: Real,
}

impl<const P: usize> SqrtInfo<P> {
    pub(super) fn new() -> Self {
        Self {
            r: SMatrix::zeros(),
            z: SVector::zeros(),
            rss: 0.0,
            weight: 0.0,
        }
    }

    /// Multiply all past information by `lambda` (exponential forgetting).
    pub(super) fn forget(&mut self, lambda: Real) {
        let s = libm::Libm::<Real>::sqrt(lambda);
        self.r *= s;
        self.z *= s;
        self.rss *= lambda;
        self.weight *= lambda;
    }

    /// Add one row `h`, observation `y`, unit weight.
    pub(super) fn add(&mut self, h: &SVector<Real, P>, y: Real) {
        let mut x = *h;
        let mut yy = y;
        for j in 0..P {
            if x[j] == 0.0 {
                continue;
            }
            let rjj = self.r[(j, j)];
            let rho = libm::Libm::<Real>::hypot(rjj, x[j]);
            let (c, s) = (rjj / rho, x[j] / rho);
            self.r[(j, j)] = rho;
            for k in j + 1..P {
                let (a, b) = (self.r[(j, k)], x[k]);
                self.r[(j, k)] = c * a + s * b;
                x[k] = -s * a + c * b;
            }
            let (a, b) = (self.z[j], yy);
            self.z[j] = c * a + s * b;
            yy = -s * a + c * b;
        }
        self.rss += yy * yy;
        self.weight += 1.0;
    }

    /// Least-squares solution of `min |R x − z|² + ridge |x|²`, or `None` if singular.
    pub(super) fn solve(&self, ridge: Real) -> Option<SVector<Real, P>> {
        let mut a = self.clone();
        if ridge > 0.0 {
            let s = libm::Libm::<Real>::sqrt(ridge);
            for j in 0..P {
                let mut e = SVector::<Real, P>::zeros();
                e[j] = s;
                a.add(&e, 0.0);
            }
        }
        let dmax = (0..P).map(|j| fabs(a.r[(j, j)])).fold(0.0, Real::max);
        let mut x = SVector::<Real, P>::zeros();
        for i in (0..P).rev() {
            let d = a.r[(i, i)];
            if !(fabs(d) > RANK_TOL * dmax) {
                return None;
            }
            let mut acc = a.z[i];
            for k in i + 1..P {
                acc -= a.r[(i, k)] * x[k];
            }
            x[i] = acc / d;
        }
        x.iter().all(|v| v.is_finite()).then_some(x)
    }

    /// The diagonal of `(RᵀR)⁻¹` (the parameters' variances per unit residual variance): the
    /// squared row norms of `R⁻¹`; `None` if singular.
    pub(super) fn inverse_diag(&self) -> Option<SVector<Real, P>> {
        let dmax = (0..P).map(|j| fabs(self.r[(j, j)])).fold(0.0, Real::max);
        if (0..P).any(|j| !(fabs(self.r[(j, j)]) > 1e-13 * dmax)) {
            return None;
        }
        // Column j of R⁻¹ by back substitution of the unit vector e_j.
        let mut out = SVector::<Real, P>::zeros();
        for j in 0..P {
            let mut x = SVector::<Real, P>::zeros();
            for i in (0..=j).rev() {
                let mut acc = if i == j { 1.0 } else { 0.0 };
                for k in i + 1..=j {
                    acc -= self.r[(i, k)] * x[k];
                }
                x[i] = acc / self.r[(i, i)];
                out[i] += x[i] * x[i];
            }
        }
        out.iter().all(|v| v.is_finite()).then_some(out)
    }

    /// Condition number of the regression matrix with its columns scaled to unit norm (∞ if a
    /// column is zero or the columns are dependent). Column scaling removes the arbitrary units of
    /// the regressors, so the figure measures only how well the data separate them.
    pub(super) fn cond_normalised(&self) -> Real {
        let norms: SVector<Real, P> = SVector::from_fn(|j, _| self.r.column(j).norm());
        let nmax = norms.max();
        if !(nmax > 0.0) || norms.iter().any(|&c| !(c > ZERO_COLUMN * nmax)) {
            return Real::INFINITY;
        }
        let a = SMatrix::<Real, P, P>::from_fn(|i, j| self.r[(i, j)] / norms[j]);
        cond_of(&a)
    }

    /// Smallest singular value of `R` (of the weighted regression matrix).
    pub(super) fn sigma_min(&self) -> Real {
        singular_values(self.r).min()
    }
}

/// Singular values by one-sided (Hestenes) Jacobi rotations: accurate for small dense matrices and
/// free of the dimension trait bounds nalgebra's SVD needs in generic code.
pub(super) fn singular_values<const P: usize>(mut a: SMatrix<Real, P, P>) -> SVector<Real, P> {
    for _sweep in 0..60 {
        let mut off = 0.0 as Real;
        for p in 0..P {
            for q in p + 1..P {
                let (mut alpha, mut beta, mut gamma) = (0.0, 0.0, 0.0);
                for i in 0..P {
                    alpha += a[(i, p)] * a[(i, p)];
                    beta += a[(i, q)] * a[(i, q)];
                    gamma += a[(i, p)] * a[(i, q)];
                }
                let scale = libm::Libm::<Real>::sqrt(alpha * beta);
                if !(scale > 0.0) || fabs(gamma) <= JACOBI_TOL * scale {
                    continue;
                }
                off = off.max(fabs(gamma) / scale);
                let zeta = (beta - alpha) / (2.0 * gamma);
                let t = zeta.signum() / (fabs(zeta) + libm::Libm::<Real>::sqrt(1.0 + zeta * zeta));
                let c = 1.0 / libm::Libm::<Real>::sqrt(1.0 + t * t);
                let s = c * t;
                for i in 0..P {
                    let (x, y) = (a[(i, p)], a[(i, q)]);
                    a[(i, p)] = c * x - s * y;
                    a[(i, q)] = s * x + c * y;
                }
            }
        }
        if off <= JACOBI_TOL {
            break;
        }
    }
    SVector::from_fn(|j, _| a.column(j).norm())
}

pub(super) fn cond_of<const P: usize>(a: &SMatrix<Real, P, P>) -> Real {
    let s = singular_values(*a);
    let (smax, smin) = (s.max(), s.min());
    if smin > 0.0 {
        smax / smin
    } else {
        Real::INFINITY
    }
}
