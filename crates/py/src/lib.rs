//! Python bindings of the mpo-ahrs core (module `mpo_ahrs._core`).
use pyo3::prelude::*;

mod estimators;
mod magcal;
mod measurement;
mod mpc;

#[pymodule]
fn _core(m: &Bound<'_, PyModule>) -> PyResult<()> {
    estimators::register(m)?;
    magcal::register(m)?;
    measurement::register(m)?;
    mpc::register(m)?;
    Ok(())
}
