//! Python bindings of the measurement models (`mpo_ahrs_core::model::measurement`), vectorised:
//! numpy arrays in, numpy arrays out, one core function per sample; and the angle wrap they use.

use numpy::ndarray::{Array1, Array2};
use numpy::{IntoPyArray, PyArray1, PyArray2, PyReadonlyArray1, PyReadonlyArray2, PyUntypedArrayMethods};
use pyo3::exceptions::PyValueError;
use pyo3::prelude::*;

use mpo_ahrs_core::math::rotation;
use mpo_ahrs_core::model::measurement;
use nalgebra::Vector3;

/// Rows of an (n, 3) array as vectors.
fn vectors(name: &str, a: &PyReadonlyArray2<'_, f64>) -> PyResult<Vec<Vector3<f64>>> {
    let shape = a.shape();
    if shape[1] != 3 {
        return Err(PyValueError::new_err(format!("{name} must have shape (n, 3), got ({}, {})", shape[0], shape[1])));
    }
    Ok(a.as_array().rows().into_iter().map(|r| Vector3::new(r[0], r[1], r[2])).collect())
}

fn same_length(name: &str, a: &PyReadonlyArray1<'_, f64>, n: usize) -> PyResult<Vec<f64>> {
    if a.len() != n {
        return Err(PyValueError::new_err(format!("{name} has {} samples, expected {n}", a.len())));
    }
    Ok(a.as_array().iter().copied().collect())
}

/// Tilt-compensated magnetic heading (6)-(7), atan2(-M_h_y, M_h_x) in [0, 2 pi) (rad), of
/// body-frame (FRD) field samples m (n, 3) at roll and pitch (n,) (rad).
#[pyfunction]
fn magnetic_heading<'py>(
    py: Python<'py>,
    m: PyReadonlyArray2<'py, f64>,
    roll: PyReadonlyArray1<'py, f64>,
    pitch: PyReadonlyArray1<'py, f64>,
) -> PyResult<Bound<'py, PyArray1<f64>>> {
    let m = vectors("m", &m)?;
    let (roll, pitch) = (same_length("roll", &roll, m.len())?, same_length("pitch", &pitch, m.len())?);
    let out: Array1<f64> = (0..m.len()).map(|i| measurement::magnetic_heading(&m[i], roll[i], pitch[i])).collect();
    Ok(out.into_pyarray(py))
}

/// Roll and pitch (rad) of specific-force samples f (n, 3) m/s^2 (FRD) taken as gravity alone:
/// roll = atan2(-f_y, -f_z), pitch = atan2(f_x, sqrt(f_y^2 + f_z^2)).
#[pyfunction]
fn tilt_from_accel<'py>(
    py: Python<'py>,
    f: PyReadonlyArray2<'py, f64>,
) -> PyResult<(Bound<'py, PyArray1<f64>>, Bound<'py, PyArray1<f64>>)> {
    let (roll, pitch): (Vec<f64>, Vec<f64>) = vectors("f", &f)?.iter().map(measurement::tilt_from_accel).unzip();
    Ok((roll.into_pyarray(py), pitch.into_pyarray(py)))
}

/// Kinematic acceleration in the body frame (n, 3) m/s^2: omega x v_b + a_t v_b / |v_b| for body
/// rates omega (n, 3) rad/s, body velocities v_b (n, 3) m/s held constant in body axes and
/// along-track accelerations a_t (n,) m/s^2. The accelerometer measures f = a_b - g_b.
#[pyfunction]
fn kinematic_accel<'py>(
    py: Python<'py>,
    omega: PyReadonlyArray2<'py, f64>,
    v_b: PyReadonlyArray2<'py, f64>,
    along_track: PyReadonlyArray1<'py, f64>,
) -> PyResult<Bound<'py, PyArray2<f64>>> {
    let (w, v) = (vectors("omega", &omega)?, vectors("v_b", &v_b)?);
    if v.len() != w.len() {
        return Err(PyValueError::new_err(format!("v_b has {} samples, expected {}", v.len(), w.len())));
    }
    let a_t = same_length("along_track", &along_track, w.len())?;
    let mut out = Array2::zeros((w.len(), 3));
    for (i, mut row) in out.rows_mut().into_iter().enumerate() {
        let a = measurement::kinematic_accel(&w[i], &v[i], a_t[i]);
        row.iter_mut().zip(a.iter()).for_each(|(o, x)| *o = *x);
    }
    Ok(out.into_pyarray(py))
}

/// Angles a (n,) rad wrapped to (-pi, pi].
#[pyfunction]
fn wrap_pi<'py>(py: Python<'py>, a: PyReadonlyArray1<'py, f64>) -> Bound<'py, PyArray1<f64>> {
    a.as_array().mapv(rotation::wrap_pi).into_pyarray(py)
}

/// Registers the measurement functions in the extension module.
pub fn register(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_function(wrap_pyfunction!(magnetic_heading, m)?)?;
    m.add_function(wrap_pyfunction!(tilt_from_accel, m)?)?;
    m.add_function(wrap_pyfunction!(kinematic_accel, m)?)?;
    m.add_function(wrap_pyfunction!(wrap_pi, m)?)?;
    Ok(())
}
