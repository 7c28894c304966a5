//! Python bindings of the Model Predictive Observer theory: Kautz networks, the
//! CARE, the Kautz-basis MPC gain and the observer gain by duality. All matrices are 2-D float64
//! numpy arrays; all times in seconds.

use mpo_ahrs_core::observer::kautz::{KautzNetwork, Pole};
use mpo_ahrs_core::linalg;
use mpo_ahrs_core::observer::mpc::{self as core_mpc, MpcDesign, PoleChoice};
use nalgebra::DMatrix;
use numpy::ndarray::{Array1, Array2};
use numpy::{IntoPyArray, PyArray1, PyArray2, PyReadonlyArray2};
use pyo3::exceptions::PyValueError;
use pyo3::prelude::*;

fn to_dmatrix(a: &PyReadonlyArray2<'_, f64>) -> DMatrix<f64> {
    let v = a.as_array();
    let (r, c) = v.dim();
    DMatrix::from_fn(r, c, |i, j| v[[i, j]])
}

fn to_numpy<'py>(py: Python<'py>, m: &DMatrix<f64>) -> Bound<'py, PyArray2<f64>> {
    Array2::from_shape_fn(m.shape(), |(i, j)| m[(i, j)]).into_pyarray(py)
}

fn to_numpy1<'py>(py: Python<'py>, v: &[f64]) -> Bound<'py, PyArray1<f64>> {
    Array1::from_vec(v.to_vec()).into_pyarray(py)
}

fn value_error(e: impl std::fmt::Display) -> PyErr {
    PyValueError::new_err(e.to_string())
}

/// Converts pole locations (real part < 0) into core poles: a real pole `p` becomes rate `−p`, a
/// pair `(re, im)` stands for `re ± j·im`.
fn pole_from_location(re: f64, im: f64) -> PyResult<Pole> {
    if !(re < 0.0) || !im.is_finite() {
        return Err(PyValueError::new_err(format!(
            "Kautz poles must have a negative real part, got {re} + {im}j"
        )));
    }
    Ok(if im == 0.0 { Pole::Real(-re) } else { Pole::Pair { alpha: -re, beta: im.abs() } })
}

/// Orthonormal Kautz network `K(t) = expm(A_k t) @ K0` for the real pole locations
/// `poles_real` (each < 0, 1/s) followed by the complex pairs `pairs` (`(re, im)` meaning
/// `re ± j im`, `re < 0`). Returns `(A_k, K0)` with `A_k` (N, N) and `K0` (N,),
/// `N = len(poles_real) + 2 len(pairs)`.
#[pyfunction]
fn kautz_network<'py>(
    py: Python<'py>,
    poles_real: Vec<f64>,
    pairs: Vec<(f64, f64)>,
) -> PyResult<(Bound<'py, PyArray2<f64>>, Bound<'py, PyArray1<f64>>)> {
    let mut poles = Vec::with_capacity(poles_real.len() + pairs.len());
    for p in poles_real {
        poles.push(pole_from_location(p, 0.0)?);
    }
    for (re, im) in pairs {
        if im == 0.0 {
            return Err(PyValueError::new_err("a pair needs a non-zero imaginary part"));
        }
        poles.push(pole_from_location(re, im)?);
    }
    let net = KautzNetwork::new(&poles).map_err(value_error)?;
    Ok((to_numpy(py, net.a()), to_numpy1(py, net.k0().as_slice())))
}

/// Stabilising solution of `A^T P + P A − P B R^{-1} B^T P + Q = 0`.
/// Returns `(P, K, eig_real, eig_imag)`: `K = R^{-1} B^T P` (LQR gain, `u = −K x`) and the
/// eigenvalues of `A − B K`, slowest first, complex pairs adjacent.
#[pyfunction]
#[allow(clippy::type_complexity)]
fn care<'py>(
    py: Python<'py>,
    a: PyReadonlyArray2<'py, f64>,
    b: PyReadonlyArray2<'py, f64>,
    q: PyReadonlyArray2<'py, f64>,
    r: PyReadonlyArray2<'py, f64>,
) -> PyResult<(
    Bound<'py, PyArray2<f64>>,
    Bound<'py, PyArray2<f64>>,
    Bound<'py, PyArray1<f64>>,
    Bound<'py, PyArray1<f64>>,
)> {
    let (a, b, q, r) = (to_dmatrix(&a), to_dmatrix(&b), to_dmatrix(&q), to_dmatrix(&r));
    if a.nrows() != a.ncols() || b.nrows() != a.nrows() || q.shape() != a.shape() || r.shape() != (b.ncols(), b.ncols()) {
        return Err(PyValueError::new_err("care: need A (n,n), B (n,m), Q (n,n), R (m,m)"));
    }
    let sol = py.allow_threads(|| linalg::care(&a, &b, &q, &r)).map_err(value_error)?;
    Ok((
        to_numpy(py, &sol.p),
        to_numpy(py, &sol.k),
        to_numpy1(py, &sol.eig_re),
        to_numpy1(py, &sol.eig_im),
    ))
}

fn design(horizon: f64, terms: usize, alpha: f64, poles: Option<Vec<(f64, f64)>>) -> PyResult<MpcDesign> {
    let poles = match poles {
        None => PoleChoice::Lqr,
        Some(list) => PoleChoice::Given(
            list.into_iter()
                .map(|(re, im)| pole_from_location(re, im))
                .collect::<PyResult<Vec<_>>>()?,
        ),
    };
    Ok(MpcDesign { horizon, terms, alpha, poles })
}

/// Kautz-basis continuous-time MPC gain `K_mpc = K(0)^T Ω^{-1} Ψ` (m, n) for
/// `x_dot = A x + B u` with weights `Q`, `R`, horizon `horizon` (s), `terms` basis functions per
/// input and exponential weighting `alpha` (1/s). `poles=None` takes the LQR closed-loop poles;
/// otherwise a list of `(re, im)` pole locations (`im == 0`: real pole, `im > 0`: the pair
/// `re ± j im`) providing exactly `terms` functions.
#[pyfunction]
#[pyo3(signature = (a, b, q, r, horizon, terms, alpha=0.0, poles=None))]
#[allow(clippy::too_many_arguments)]
fn mpc_gain<'py>(
    py: Python<'py>,
    a: PyReadonlyArray2<'py, f64>,
    b: PyReadonlyArray2<'py, f64>,
    q: PyReadonlyArray2<'py, f64>,
    r: PyReadonlyArray2<'py, f64>,
    horizon: f64,
    terms: usize,
    alpha: f64,
    poles: Option<Vec<(f64, f64)>>,
) -> PyResult<Bound<'py, PyArray2<f64>>> {
    let (a, b, q, r) = (to_dmatrix(&a), to_dmatrix(&b), to_dmatrix(&q), to_dmatrix(&r));
    let d = design(horizon, terms, alpha, poles)?;
    let k = py.allow_threads(|| core_mpc::mpc_gain(&d, &a, &b, &q, &r)).map_err(value_error)?;
    Ok(to_numpy(py, &k))
}

/// Model Predictive Observer gain `L = K_mpc(F^T, H^T, Q, R)^T` (n, p) for the linearisation
/// `F` (n, n), `H` (p, n), with LQR poles. Tends to the Kalman-Bucy gain for long horizons.
#[pyfunction]
#[pyo3(signature = (f, h, q, r, horizon, terms, alpha=0.0))]
#[allow(clippy::too_many_arguments)]
fn observer_gain<'py>(
    py: Python<'py>,
    f: PyReadonlyArray2<'py, f64>,
    h: PyReadonlyArray2<'py, f64>,
    q: PyReadonlyArray2<'py, f64>,
    r: PyReadonlyArray2<'py, f64>,
    horizon: f64,
    terms: usize,
    alpha: f64,
) -> PyResult<Bound<'py, PyArray2<f64>>> {
    let (f, h, q, r) = (to_dmatrix(&f), to_dmatrix(&h), to_dmatrix(&q), to_dmatrix(&r));
    let d = design(horizon, terms, alpha, None)?;
    let l = py.allow_threads(|| core_mpc::observer_gain(&f, &h, &q, &r, &d)).map_err(value_error)?;
    Ok(to_numpy(py, &l))
}

/// Registers `kautz_network`, `care`, `mpc_gain` and `observer_gain` in the extension module.
pub fn register(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_function(wrap_pyfunction!(kautz_network, m)?)?;
    m.add_function(wrap_pyfunction!(care, m)?)?;
    m.add_function(wrap_pyfunction!(mpc_gain, m)?)?;
    m.add_function(wrap_pyfunction!(observer_gain, m)?)?;
    Ok(())
}
