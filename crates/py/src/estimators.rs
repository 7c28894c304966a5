//! Python classes of the estimators: one generic binding over the core's `Estimator` trait,
//! so every estimator gets the same batch (`process`) and streaming (`update_*`) API.

use numpy::{PyArray1, PyArray2, PyArrayMethods, PyReadonlyArray1, PyReadonlyArray2, PyUntypedArrayMethods};
use pyo3::exceptions::{PyTypeError, PyValueError};
use pyo3::prelude::*;
use pyo3::types::{PyDict, PyList};

use mpo_ahrs_core::aiding::gps::BodyVelocity;
use mpo_ahrs_core::aiding::disturbance::DisturbanceSettings;
use mpo_ahrs_core::driver::{run_with, Estimator, Output, Streams};
use mpo_ahrs_core::filter::euler::ekf::{Ekf, EkfSettings};
use mpo_ahrs_core::filter::error_state::eskf::Eskf;
use mpo_ahrs_core::filter::error_state::smoother::smooth;
use mpo_ahrs_core::filter::error_state::EsSettings;
use mpo_ahrs_core::flags;
use mpo_ahrs_core::filter::error_state::esmpo::{Esmpo, EsmpoSettings};
use mpo_ahrs_core::filter::euler::mpo::{Mpo, MpoSettings};
use mpo_ahrs_core::observer::design::{GainPolicy, GainStats};
use mpo_ahrs_core::model::noise::NoiseSettings;
use mpo_ahrs_core::presets::Vehicle;
use mpo_ahrs_core::filter::lifecycle::State;
use nalgebra::Vector3;
use std::any::Any;

/// Checks one stream: finite values and strictly increasing timestamps, naming the sample.
fn check_stream(name: &str, t: &[f64], rows: &[f64], width: usize, last_t: f64) -> PyResult<()> {
    if rows.len() != t.len() * width {
        return Err(PyValueError::new_err(format!(
            "{name}: {} timestamps but {} values (expected {} per sample)",
            t.len(),
            rows.len(),
            width
        )));
    }
    // One pass without per-sample branches for the usual, valid input; the loop below names
    // the first bad sample otherwise.
    let increasing = t.first().map_or(true, |&t0| t0 > last_t) && t.windows(2).fold(true, |ok, w| ok & (w[1] > w[0]));
    if increasing && all_finite(t) && all_finite(rows) {
        return Ok(());
    }
    let mut prev = last_t;
    for (i, &ti) in t.iter().enumerate() {
        if !ti.is_finite() {
            return Err(PyValueError::new_err(format!("{name}: timestamp of sample {i} is not finite ({ti})")));
        }
        if ti <= prev {
            return Err(PyValueError::new_err(format!(
                "{name}: timestamp of sample {i} ({ti} s) does not increase (previous {prev} s); samples must be in time order without duplicates"
            )));
        }
        prev = ti;
        if let Some(j) = rows[i * width..(i + 1) * width].iter().position(|v| !v.is_finite()) {
            return Err(PyValueError::new_err(format!("{name}: sample {i} (t = {ti} s) has a non-finite value in column {j}")));
        }
    }
    Ok(())
}

/// Whether every value is finite: `x · 0` is 0 for finite `x` and NaN otherwise, summed in eight
/// independent lanes so that the loop vectorises.
fn all_finite(v: &[f64]) -> bool {
    let mut acc = [0.0f64; 8];
    let chunks = v.chunks_exact(8);
    let rest = chunks.remainder();
    for c in chunks {
        for (a, x) in acc.iter_mut().zip(c) {
            *a += x * 0.0;
        }
    }
    acc.iter().chain(rest).fold(0.0, |a, x| a + x * 0.0) == 0.0
}

fn rows<const W: usize>(flat: &[f64]) -> &[[f64; W]] {
    // SAFETY: [f64; W] has the layout of W consecutive f64, and the length is a multiple of W
    // (checked by `check_stream`).
    unsafe { core::slice::from_raw_parts(flat.as_ptr() as *const [f64; W], flat.len() / W) }
}

fn vec3(name: &str, v: &[f64]) -> PyResult<Vector3<f64>> {
    if v.len() != 3 || v.iter().any(|x| !x.is_finite()) {
        return Err(PyValueError::new_err(format!("{name} must be 3 finite numbers, got {v:?}")));
    }
    Ok(Vector3::new(v[0], v[1], v[2]))
}

/// The numpy output arrays of a chunk, as flat row-major slices.
struct OutputArrays<'a> {
    quat: &'a mut [f64],
    euler: &'a mut [f64],
    bias: &'a mut [f64],
    sigma: &'a mut [f64],
    flags: &'a mut [u32],
}

impl OutputArrays<'_> {
    /// Writes row `k`.
    fn store(&mut self, k: usize, o: &Output) {
        self.quat[4 * k..4 * k + 4].copy_from_slice(&o.quat);
        self.euler[3 * k..3 * k + 3].copy_from_slice(&o.euler);
        self.bias[3 * k..3 * k + 3].copy_from_slice(&o.gyro_bias);
        self.sigma[3 * k..3 * k + 3].copy_from_slice(&o.sigma);
        self.flags[k] = o.flags;
    }
}

/// `driver::run` over `s`, writing each row straight into the numpy arrays `out` (which have
/// exactly one row per IMU sample).
fn run_into<E: Estimator>(est: &mut E, s: &Streams<'_>, out: &mut OutputArrays<'_>) {
    let mut k = 0;
    run_with(est, s, |o| {
        out.store(k, &o);
        k += 1;
    });
}

/// State shared by every estimator binding: the time of the last sample per stream, for the
/// ordering checks across calls.
#[derive(Default, Clone, Copy)]
struct Clock {
    imu: f64,
    mag: f64,
    gps: f64,
}

impl Clock {
    fn new() -> Self {
        Self { imu: f64::NEG_INFINITY, mag: f64::NEG_INFINITY, gps: f64::NEG_INFINITY }
    }
}

type Arr1<'py> = Option<PyReadonlyArray1<'py, f64>>;
type Arr2<'py> = Option<PyReadonlyArray2<'py, f64>>;

fn slice_or_empty<'a>(a: &'a Option<PyReadonlyArray1<'_, f64>>) -> PyResult<&'a [f64]> {
    match a {
        Some(x) => x.as_slice().map_err(|_| PyValueError::new_err("arrays must be contiguous")),
        None => Ok(&[]),
    }
}

fn slice2_or_empty<'a>(name: &str, a: &'a Option<PyReadonlyArray2<'_, f64>>, width: usize) -> PyResult<&'a [f64]> {
    match a {
        Some(x) => {
            if x.shape()[1] != width {
                return Err(PyValueError::new_err(format!("{name} must have {width} columns, got {}", x.shape()[1])));
            }
            // `as_slice` also takes a column-major (Fortran-order) array, whose memory is not
            // the rows: refuse it rather than read the columns as rows.
            let contiguous = if x.is_c_contiguous() { x.as_slice().ok() } else { None };
            contiguous.ok_or_else(|| {
                PyValueError::new_err(format!("{name} must be C-contiguous (row-major): pass np.ascontiguousarray({name})"))
            })
        }
        None => Ok(&[]),
    }
}

/// Checks the arrays of a chunk first, so that bad samples raise instead of producing NaN, runs
/// `runner` on them (without the GIL), which writes one row per IMU sample, and returns the rows
/// as a dict of arrays.
#[allow(clippy::too_many_arguments)]
fn process_with<'py>(
    py: Python<'py>,
    clock: &mut Clock,
    t_imu: PyReadonlyArray1<'py, f64>,
    imu: PyReadonlyArray2<'py, f64>,
    t_mag: Arr1<'py>,
    mag: Arr2<'py>,
    t_gps: Arr1<'py>,
    gps: Arr2<'py>,
    runner: impl FnOnce(&Streams<'_>, &mut OutputArrays<'_>) + Send,
) -> PyResult<Bound<'py, PyDict>> {
    let ti = t_imu.as_slice().map_err(|_| PyValueError::new_err("t_imu must be contiguous"))?;
    let imu = Some(imu);
    let im = slice2_or_empty("imu", &imu, 6)?;
    let tm = slice_or_empty(&t_mag)?;
    let mg = slice2_or_empty("mag", &mag, 3)?;
    let tg = slice_or_empty(&t_gps)?;
    let gp = slice2_or_empty("gps", &gps, 6)?;
    if t_mag.is_some() != mag.is_some() || t_gps.is_some() != gps.is_some() {
        return Err(PyTypeError::new_err("give timestamps and values together (t_mag with mag, t_gps with gps)"));
    }
    check_stream("imu", ti, im, 6, clock.imu)?;
    check_stream("mag", tm, mg, 3, clock.mag)?;
    check_stream("gps", tg, gp, 6, clock.gps)?;
    let streams = Streams { t_imu: ti, imu: rows::<6>(im), t_mag: tm, mag: rows::<3>(mg), t_gps: tg, gps: rows::<6>(gp) };
    let n = ti.len();
    // SAFETY: uninitialised, but `run_into` writes every row (one per IMU sample) before the
    // arrays are handed to Python.
    let (quat, euler, bias, sigma, fl) = unsafe {
        (
            PyArray2::<f64>::new(py, [n, 4], false),
            PyArray2::<f64>::new(py, [n, 3], false),
            PyArray2::<f64>::new(py, [n, 3], false),
            PyArray2::<f64>::new(py, [n, 3], false),
            PyArray1::<u32>::new(py, [n], false),
        )
    };
    {
        // SAFETY: freshly created, contiguous arrays that nothing else references yet.
        let mut out = unsafe {
            OutputArrays {
                quat: quat.as_slice_mut()?,
                euler: euler.as_slice_mut()?,
                bias: bias.as_slice_mut()?,
                sigma: sigma.as_slice_mut()?,
                flags: fl.as_slice_mut()?,
            }
        };
        py.allow_threads(|| runner(&streams, &mut out));
    }
    clock.imu = ti.last().copied().unwrap_or(clock.imu);
    clock.mag = tm.last().copied().unwrap_or(clock.mag);
    clock.gps = tg.last().copied().unwrap_or(clock.gps);
    let d = PyDict::new(py);
    d.set_item("quat", quat)?;
    d.set_item("euler", euler)?;
    d.set_item("gyro_bias", bias)?;
    d.set_item("sigma", sigma)?;
    d.set_item("flags", fl)?;
    Ok(d)
}

fn check_time(name: &str, t: f64, last: &mut f64) -> PyResult<()> {
    if !t.is_finite() || t <= *last {
        return Err(PyValueError::new_err(format!("{name}: timestamp {t} s does not increase (previous {} s)", *last)));
    }
    *last = t;
    Ok(())
}

/// One output row as a dict of numpy arrays (and the flags as an int): the arrays are made here,
/// not from lists in Python, which was most of a streamed sample's cost.
fn output_to_dict<'py>(py: Python<'py>, o: &Output) -> PyResult<Bound<'py, PyDict>> {
    let d = PyDict::new(py);
    d.set_item("quat", PyArray1::from_slice(py, &o.quat))?;
    d.set_item("euler", PyArray1::from_slice(py, &o.euler))?;
    d.set_item("gyro_bias", PyArray1::from_slice(py, &o.gyro_bias))?;
    d.set_item("sigma", PyArray1::from_slice(py, &o.sigma))?;
    d.set_item("flags", o.flags)?;
    Ok(d)
}

/// Reads keyword settings into a settings struct through a table of named setters, so that an
/// unknown key is refused with the list of valid ones.
fn apply_settings<S>(
    kind: &str,
    s: &mut S,
    kwargs: Option<&Bound<'_, PyDict>>,
    set: &dyn Fn(&mut S, &str, &Bound<'_, PyAny>) -> PyResult<bool>,
    names: &[&str],
) -> PyResult<()> {
    if let Some(kw) = kwargs {
        for (k, v) in kw.iter() {
            let key: String = k.extract()?;
            // A value of the wrong type fails in the extraction with a TypeError or OverflowError
            // that names neither the setting nor the value: say both, as a ValueError like every
            // other invalid setting.
            let known = set(s, &key, &v).map_err(|e| {
                if e.is_instance_of::<PyValueError>(v.py()) {
                    e
                } else {
                    let value = v.repr().map_or_else(|_| "?".to_string(), |r| r.to_string());
                    PyValueError::new_err(format!("invalid {kind} setting {key} = {value}: {e}"))
                }
            })?;
            if !known {
                return Err(PyValueError::new_err(format!(
                    "unknown {kind} setting {key:?}; valid settings: {}",
                    names.join(", ")
                )));
            }
        }
    }
    Ok(())
}

/// Generates, from one list of plain fields, the setting names, a keyword setter and a
/// to-dict function, so that the three can never disagree.
macro_rules! settings_table {
    ($names:ident, $set:ident, $to_dict:ident, $ty:ty, [$($field:ident),* $(,)?], $fallback:expr, $fallback_dict:expr) => {
        const $names: &[&str] = &[$(stringify!($field)),*];
        fn $set(s: &mut $ty, key: &str, v: &Bound<'_, PyAny>) -> PyResult<bool> {
            match key {
                $(stringify!($field) => s.$field = v.extract()?,)*
                _ => return $fallback(s, key, v),
            }
            Ok(true)
        }
        fn $to_dict(d: &Bound<'_, PyDict>, s: &$ty) -> PyResult<()> {
            $(d.set_item(stringify!($field), s.$field)?;)*
            $fallback_dict(d, s)
        }
    };
}

type Aiding = mpo_ahrs_core::aiding::gps::AidingSettings;
use mpo_ahrs_core::aiding::heading_sources::{HeadingSourceSettings, HeadingSources};

/// The aiding settings that are not plain numbers or flags.
fn set_aiding_special(a: &mut Aiding, key: &str, v: &Bound<'_, PyAny>) -> PyResult<bool> {
    match key {
        "body_velocity" => {
            let s: String = v.extract()?;
            a.body_velocity = match s.as_str() {
                "forward" => BodyVelocity::Forward,
                "gps" => BodyVelocity::FromGps,
                _ => return Err(PyValueError::new_err(format!("body_velocity must be 'forward' or 'gps', got {s:?}"))),
            }
        }
        "heading_correction" => {
            let c: Vec<f64> = v.extract()?;
            a.heading_correction = c
                .try_into()
                .map_err(|_| PyValueError::new_err("heading_correction must be 5 numbers [A, B, C, D, E] (rad)"))?;
        }
        _ => return Ok(false),
    }
    Ok(true)
}

fn body_velocity_name(b: BodyVelocity) -> &'static str {
    if b == BodyVelocity::Forward { "forward" } else { "gps" }
}

fn aiding_special_to_dict(d: &Bound<'_, PyDict>, a: &Aiding) -> PyResult<()> {
    d.set_item("body_velocity", body_velocity_name(a.body_velocity))?;
    d.set_item("heading_correction", PyList::new(d.py(), a.heading_correction)?)
}

settings_table!(
    AIDING_PLAIN, set_aiding, aiding_to_dict, Aiding,
    [gravity, accel_reject, accel_soft, accel_compensation, gps_timeout, gps_min_speed,
     gps_course_is_heading, declination, use_mag, gps_accel_update, accel_when_gps, gps_max_accel_mismatch,
     gps_glitch_recover, gps_gate_sigma, gps_latency, gps_velocity_from_positions, gps_position_noise, track_starts_heading],
    |a: &mut Aiding, k: &str, v: &Bound<'_, PyAny>| {
        if set_heading_sources(&mut a.heading_sources, k, v)? { Ok(true) } else { set_aiding_special(a, k, v) }
    },
    |d: &Bound<'_, PyDict>, a: &Aiding| {
        heading_sources_to_dict(d, &a.heading_sources)?;
        aiding_special_to_dict(d, a)
    }
);

settings_table!(
    HEADING_SOURCE_NAMES, set_heading_sources, heading_sources_to_dict, HeadingSourceSettings,
    [mag_course_check, mag_course_tau, mag_course_max_rms, mag_course_trust_rms, mag_course_min_fixes, online_harmonic,
     online_hard_iron, mag_wait_for_hard_iron, expected_field_norm, expected_field_dip, hard_iron_error_tau],
    |_s: &mut HeadingSourceSettings, _k: &str, _v: &Bound<'_, PyAny>| Ok(false),
    |_d: &Bound<'_, PyDict>, _s: &HeadingSourceSettings| Ok(())
);

/// All aiding setting names, plain and special.
pub(crate) fn aiding_names() -> Vec<&'static str> {
    AIDING_PLAIN.iter().copied().chain(["body_velocity", "heading_correction"]).chain(HEADING_SOURCE_NAMES.iter().copied()).collect()
}

// The magnetic field-norm / dip gate: `mag_gate` of the Euler filters, part of the ES
// disturbance settings.
settings_table!(
    MAG_GATE_NAMES, set_mag_gate, mag_gate_to_dict, DisturbanceSettings,
    [mag_rejection, mag_norm_tol, mag_dip_tol, mag_ref_tau, mag_accept_time, mag_new_min_gyro, mag_undisturbed_time,
     mag_lp_tau],
    |_s: &mut DisturbanceSettings, _k: &str, _v: &Bound<'_, PyAny>| Ok(false),
    |_d: &Bound<'_, PyDict>, _s: &DisturbanceSettings| Ok(())
);

settings_table!(
    NOISE_NAMES, set_noise, noise_to_dict, NoiseSettings,
    [gyro_bias, gyro_noise, bias_walk, tilt_noise, heading_noise, course_noise, accel_meas_noise, gate_sigma,
     init_tilt_sigma, init_heading_sigma, init_bias_sigma],
    |_s: &mut NoiseSettings, _k: &str, _v: &Bound<'_, PyAny>| Ok(false),
    |_d: &Bound<'_, PyDict>, _s: &NoiseSettings| Ok(())
);

settings_table!(
    EKF_NAMES, set_ekf, ekf_to_dict, EkfSettings,
    [gate_timeout, max_imu_gap],
    |s: &mut EkfSettings, k: &str, v: &Bound<'_, PyAny>| {
        if set_noise(&mut s.noise, k, v)? || set_mag_gate(&mut s.mag_gate, k, v)? { Ok(true) } else { set_aiding(&mut s.aiding, k, v) }
    },
    |d: &Bound<'_, PyDict>, s: &EkfSettings| {
        noise_to_dict(d, &s.noise)?;
        mag_gate_to_dict(d, &s.mag_gate)?;
        aiding_to_dict(d, &s.aiding)
    }
);

fn ekf_names() -> Vec<&'static str> {
    NOISE_NAMES.iter().chain(EKF_NAMES).chain(MAG_GATE_NAMES).copied().chain(aiding_names()).collect()
}

/// The state of an estimator (`state()`), opaque: its only use is `set_state`.
#[pyclass(module = "mpo_ahrs._core", frozen)]
pub struct EstimatorState {
    state: Box<dyn Any + Send + Sync>,
    estimator: &'static str,
}

#[pymethods]
impl EstimatorState {
    fn __repr__(&self) -> String {
        format!("<{} state>", self.estimator)
    }
}

/// Generates an estimator class with the shared batch (`process`) and streaming (`update_*`)
/// API around a core estimator type, its settings type and settings table.
macro_rules! estimator_class {
    ($(#[$doc:meta])* $py:ident, $label:literal, $inner:ty, $settings:ty, $new:expr, $set:ident, $to_dict:ident, $names:expr, $extra:ident) => {
        $(#[$doc])*
        #[pyclass(module = "mpo_ahrs._core")]
        pub struct $py {
            inner: $inner,
            settings: $settings,
            clock: Clock,
        }

        #[pymethods]
        impl $py {
            #[new]
            #[pyo3(signature = (**kwargs))]
            fn new(kwargs: Option<&Bound<'_, PyDict>>) -> PyResult<Self> {
                let mut s = <$settings>::default();
                apply_settings($label, &mut s, kwargs, &$set, &Self::setting_names())?;
                let inner = $new(s).map_err(|e| PyValueError::new_err(format!("invalid {} settings: {e}", $label)))?;
                Ok(Self { inner, settings: s, clock: Clock::new() })
            }

            /// Names of the keyword settings.
            #[staticmethod]
            fn setting_names() -> Vec<&'static str> {
                $names
            }

            /// The settings in force, as a dict.
            fn settings<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
                let d = PyDict::new(py);
                $to_dict(&d, &self.settings)?;
                Ok(d)
            }

            /// Runs a chunk: `t_imu` (n,) s, `imu` (n, 6) gyro rad/s + specific force m/s^2
            /// (body); optional `t_mag`/`mag` (m, 3) and `t_gps`/`gps` (k, 6: lat deg, lon deg,
            /// alt m, vel NED m/s). Returns a dict of arrays, one row per IMU sample: `quat`
            /// (n, 4) body-to-NED, `euler` (n, 3) rad, `gyro_bias` (n, 3) rad/s, `sigma` (n, 3)
            /// rad, `flags` (n,) uint32. State is kept between calls.
            #[pyo3(signature = (t_imu, imu, t_mag=None, mag=None, t_gps=None, gps=None))]
            #[allow(clippy::too_many_arguments)]
            fn process<'py>(
                &mut self,
                py: Python<'py>,
                t_imu: PyReadonlyArray1<'py, f64>,
                imu: PyReadonlyArray2<'py, f64>,
                t_mag: Arr1<'py>,
                mag: Arr2<'py>,
                t_gps: Arr1<'py>,
                gps: Arr2<'py>,
            ) -> PyResult<Bound<'py, PyDict>> {
                let inner = &mut self.inner;
                process_with(py, &mut self.clock, t_imu, imu, t_mag, mag, t_gps, gps, |s, out| run_into(inner, s, out))
            }

            /// One IMU sample: gyro (rad/s, averaged over the interval ending at `t`) and
            /// specific force (m/s^2).
            fn update_imu(&mut self, t: f64, gyro: Vec<f64>, accel: Vec<f64>) -> PyResult<()> {
                let (g, a) = (vec3("gyro", &gyro)?, vec3("accel", &accel)?);
                check_time("imu", t, &mut self.clock.imu)?;
                self.inner.update_imu(t, &g, &a);
                Ok(())
            }

            /// One magnetometer sample (body frame, uT).
            fn update_mag(&mut self, t: f64, mag: Vec<f64>) -> PyResult<()> {
                let m = vec3("mag", &mag)?;
                check_time("mag", t, &mut self.clock.mag)?;
                self.inner.update_mag(t, &m);
                Ok(())
            }

            /// One GPS fix: `lla` (lat deg, lon deg, alt m) and NED velocity (m/s).
            fn update_gps(&mut self, t: f64, lla: Vec<f64>, vel_ned: Vec<f64>) -> PyResult<()> {
                let (p, v) = (vec3("lla", &lla)?, vec3("vel_ned", &vel_ned)?);
                check_time("gps", t, &mut self.clock.gps)?;
                self.inner.update_gps(t, &p, &v);
                Ok(())
            }

            /// The current estimate (and the flags since the last call) as a dict.
            fn output<'py>(&mut self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
                output_to_dict(py, &self.inner.take_output())
            }

            /// Estimator-specific statistics (e.g. gain computations of the MPO).
            fn stats<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
                $extra(py, &self.inner)
            }

            /// Back to the un-started state of a new estimator with the same settings.
            fn reset(&mut self) {
                self.inner.reset();
                self.clock = Clock::new();
            }

            /// Sets the heading (yaw, rad, NED) outright, keeping roll, pitch and the gyro bias;
            /// ValueError before the filter has started.
            fn set_heading(&mut self, yaw: f64) -> PyResult<()> {
                self.inner.set_yaw(yaw).map_err(PyValueError::new_err)
            }

            /// The whole state (with the times of the last samples), for `set_state`.
            fn state(&self) -> EstimatorState {
                EstimatorState { state: Box::new((self.inner.state(), self.clock)), estimator: $label }
            }

            /// Restores a state taken with `state()` from an estimator of the same kind and
            /// settings: the output continues exactly as that estimator's did.
            fn set_state(&mut self, state: &EstimatorState) -> PyResult<()> {
                let (st, clock) = state
                    .state
                    .downcast_ref::<(State<$inner>, Clock)>()
                    .ok_or_else(|| PyValueError::new_err(format!("a state of the {} cannot be given to the {}", state.estimator, $label)))?;
                self.inner.set_state(st).map_err(PyValueError::new_err)?;
                self.clock = *clock;
                Ok(())
            }

            /// The magnetometer's verdict against the GPS course and its online calibration:
            /// `trust` ("unproven", "trusted", "distrusted"), `disagreement_rms` (rad or None),
            /// `online` (whether the online calibration runs), `stage` ("off", "collecting",
            /// "level", "harmonic"), `published` (its heading replaces the configured one),
            /// `fixes`, `turns` (full turns of the course seen), `sectors` (of `sectors_total`
            /// 30° sectors occupied), `largest_gap_deg`, `level_field` (`field` and `offset`,
            /// in the magnetometer's unit, or None), `harmonic` ([A, B, C, D, E] rad or None),
            /// `field_to_scatter` (the level fit's horizontal field over the RMS scatter of the
            /// samples about it, published from `min_field_to_scatter` on; None before a fit) and
            /// `hard_iron` (the turn-based hard-iron fit, None when off: `stage` "collecting" or
            /// "published", `samples`, `turns`, `sectors`, `largest_gap_deg`, `relative_sigma`,
            /// and once published `offset`, `sigma` (body, magnetometer's unit), `norm`,
            /// `vertical`, `rms`).
            fn calibration<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
                calibration_dict(py, self.inner.heading_sources())
            }
        }
    };
}

fn calibration_dict<'py>(py: Python<'py>, src: &HeadingSources) -> PyResult<Bound<'py, PyDict>> {
    use mpo_ahrs_core::aiding::heading_sources::MagTrust;
    use mpo_ahrs_core::calib::harmonic::N_SECTORS;
    let d = PyDict::new(py);
    let trust = match src.trust() {
        MagTrust::Unproven => "unproven",
        MagTrust::Trusted => "trusted",
        MagTrust::Distrusted => "distrusted",
    };
    d.set_item("trust", trust)?;
    d.set_item("disagreement_rms", src.disagreement_rms())?;
    let state = src.online_state();
    d.set_item("online", state.is_some())?;
    d.set_item("stage", state.map_or("off", |s| s.stage.name()))?;
    d.set_item("published", src.learned_in_use())?;
    d.set_item("fixes", state.map_or(0, |s| s.fixes))?;
    d.set_item("turns", state.map_or(0.0, |s| s.turns))?;
    d.set_item("sectors", state.map_or(0, |s| s.excitation.sectors))?;
    d.set_item("sectors_total", N_SECTORS)?;
    d.set_item("largest_gap_deg", state.map_or(360.0, |s| s.excitation.largest_gap_deg))?;
    let level = match state.and_then(|s| s.level_field) {
        Some(f) => {
            let l = PyDict::new(py);
            l.set_item("field", f.field.to_vec())?;
            l.set_item("offset", f.offset.to_vec())?;
            Some(l)
        }
        None => None,
    };
    d.set_item("level_field", level)?;
    d.set_item("harmonic", state.and_then(|s| s.harmonic).map(|c| c.to_vec()))?;
    d.set_item("field_to_scatter", state.and_then(|s| s.field_to_scatter))?;
    d.set_item("min_field_to_scatter", mpo_ahrs_core::calib::online::MIN_FIELD_TO_SCATTER)?;
    d.set_item("hard_iron", hard_iron_dict(py, src)?)?;
    Ok(d)
}

/// The hard-iron fit's state as a dict, None when it is off.
fn hard_iron_dict<'py>(py: Python<'py>, src: &HeadingSources) -> PyResult<Option<Bound<'py, PyDict>>> {
    let Some(st) = src.hard_iron_state() else { return Ok(None) };
    let d = PyDict::new(py);
    d.set_item("stage", st.stage.name())?;
    d.set_item("samples", st.samples)?;
    d.set_item("turns", st.turns)?;
    d.set_item("sectors", st.excitation.sectors)?;
    d.set_item("largest_gap_deg", st.excitation.largest_gap_deg)?;
    d.set_item("relative_sigma", st.relative_sigma)?;
    if let Some(f) = st.fit {
        d.set_item("offset", f.offset.to_vec())?;
        d.set_item("sigma", f.sigma.to_vec())?;
        d.set_item("norm", f.norm)?;
        d.set_item("vertical", f.vertical)?;
        d.set_item("rms", f.rms)?;
    }
    Ok(Some(d))
}

fn no_stats<'py, T>(py: Python<'py>, _e: &T) -> PyResult<Bound<'py, PyDict>> {
    Ok(PyDict::new(py))
}

/// The MPO gain counters as the dict `stats()` returns.
fn gain_stats<'py>(py: Python<'py>, st: GainStats) -> PyResult<Bound<'py, PyDict>> {
    let d = PyDict::new(py);
    d.set_item("gains_computed", st.computed)?;
    d.set_item("gains_failed", st.failed)?;
    Ok(d)
}

fn mpo_stats<'py>(py: Python<'py>, e: &Mpo) -> PyResult<Bound<'py, PyDict>> {
    gain_stats(py, e.correction().stats())
}

estimator_class!(
    /// Euler-angle Extended Kalman Filter. Keyword settings (SI units:
    /// rad, rad/s, m/s^2, m/s, s) are listed by `setting_names()`.
    PyEkf, "EKF", Ekf, EkfSettings, Ekf::new, set_ekf, ekf_to_dict,
    ekf_names(), no_stats
);

/// The gain policy as two settings: `gain_policy` ("every-step", "periodic", "on-change") and
/// `gain_param` (the period in s, or the relative tolerance).
fn set_mpo_special(s: &mut MpoSettings, key: &str, v: &Bound<'_, PyAny>) -> PyResult<bool> {
    let param = |p: &GainPolicy| match *p {
        GainPolicy::EveryStep => 0.0,
        GainPolicy::Periodic(x) | GainPolicy::OnChange(x) => x,
    };
    match key {
        "gain_policy" => {
            let name: String = v.extract()?;
            let x = param(&s.policy);
            s.policy = match name.as_str() {
                "every-step" => GainPolicy::EveryStep,
                "periodic" => GainPolicy::Periodic(if x > 0.0 { x } else { 1.0 }),
                "on-change" => GainPolicy::OnChange(if x > 0.0 { x } else { 0.05 }),
                _ => return Err(PyValueError::new_err(format!(
                    "gain_policy must be 'every-step', 'periodic' or 'on-change', got {name:?}"
                ))),
            };
        }
        "gain_param" => {
            let x: f64 = v.extract()?;
            s.policy = match s.policy {
                GainPolicy::EveryStep => GainPolicy::EveryStep,
                GainPolicy::Periodic(_) => GainPolicy::Periodic(x),
                GainPolicy::OnChange(_) => GainPolicy::OnChange(x),
            };
        }
        _ => return set_ekf(&mut s.filter, key, v),
    }
    Ok(true)
}

fn mpo_special_to_dict(d: &Bound<'_, PyDict>, s: &MpoSettings) -> PyResult<()> {
    let (name, x) = match s.policy {
        GainPolicy::EveryStep => ("every-step", 0.0),
        GainPolicy::Periodic(x) => ("periodic", x),
        GainPolicy::OnChange(x) => ("on-change", x),
    };
    d.set_item("gain_policy", name)?;
    d.set_item("gain_param", x)?;
    ekf_to_dict(d, &s.filter)
}

settings_table!(
    MPO_NAMES, set_mpo, mpo_to_dict, MpoSettings, [horizon, terms, alpha, q_scale],
    set_mpo_special, mpo_special_to_dict
);

estimator_class!(
    /// Kautz-basis Model Predictive Observer on the same state and
    /// measurements as the EKF: `horizon` T_p (s), `terms` N, `alpha` (1/s), `gain_policy`
    /// and `gain_param`, plus every EKF setting (used as the weights Q, R).
    PyMpo, "MPO", Mpo, MpoSettings, Mpo::new, set_mpo, mpo_to_dict,
    MPO_NAMES.iter().copied().chain(["gain_policy", "gain_param"]).chain(ekf_names()).collect(),
    mpo_stats
);

fn vehicle_of(name: &str) -> PyResult<Vehicle> {
    Vehicle::from_name(name).ok_or_else(|| {
        let names: Vec<&str> = Vehicle::ALL.iter().map(|(n, _)| *n).collect();
        let aliases: Vec<String> = Vehicle::ALIASES.iter().map(|(a, v)| format!("{a} = {}", v.name())).collect();
        PyValueError::new_err(format!("unknown vehicle {name:?}; choose one of: {} (aliases: {})", names.join(", "), aliases.join(", ")))
    })
}

/// The entries of `preset` that differ from `base`, plus the vehicle-dependent aiding entries
/// whatever their value (what the vehicle says of the course, the body velocity and levelling).
fn preset_dict<'py>(py: Python<'py>, base: &Bound<'py, PyDict>, preset: &Bound<'py, PyDict>) -> PyResult<Bound<'py, PyDict>> {
    let d = PyDict::new(py);
    for (k, v) in preset.iter() {
        let key: String = k.extract()?;
        let always = ["gps_course_is_heading", "body_velocity", "accel_when_gps", "track_starts_heading"].contains(&key.as_str());
        if always || !base.get_item(&k)?.map_or(Ok(false), |b| b.eq(&v))? {
            d.set_item(k, v)?;
        }
    }
    Ok(d)
}

/// The keyword settings of the core's vehicle preset `vehicle` (a name of `VEHICLES` or
/// `VEHICLE_ALIASES`) for `estimator` ("ekf", "mpo", "eskf", "esmpo"): the entries that differ
/// from the estimator's defaults and the vehicle-dependent aiding entries; `harmonic` when a
/// harmonic magnetometer calibration is applied (the aircraft MPO's heading weight).
#[pyfunction]
#[pyo3(signature = (vehicle, estimator, harmonic = false))]
fn vehicle_preset<'py>(py: Python<'py>, vehicle: &str, estimator: &str, harmonic: bool) -> PyResult<Bound<'py, PyDict>> {
    let v = vehicle_of(vehicle)?;
    let (base, preset) = (PyDict::new(py), PyDict::new(py));
    match estimator {
        "ekf" => {
            ekf_to_dict(&base, &EkfSettings::default())?;
            ekf_to_dict(&preset, &v.filter(EkfSettings::default()))?;
        }
        "mpo" => {
            mpo_to_dict(&base, &MpoSettings::default())?;
            mpo_to_dict(&preset, &v.mpo(MpoSettings::default(), harmonic))?;
        }
        "eskf" => {
            es_to_dict(&base, &EsSettings::default())?;
            es_to_dict(&preset, &v.error_state(EsSettings::default()))?;
        }
        "esmpo" => {
            esmpo_to_dict(&base, &EsmpoSettings::default())?;
            esmpo_to_dict(&preset, &v.esmpo(EsmpoSettings::default()))?;
        }
        _ => return Err(PyValueError::new_err(format!("unknown estimator {estimator:?}; choose one of: ekf, mpo, eskf, esmpo"))),
    }
    preset_dict(py, &base, &preset)
}

/// How the vehicle kind `vehicle` (a name of `VEHICLES` or `VEHICLE_ALIASES`) moves, as the
/// core's presets assume: `name` (its name in `VEHICLES`), `course_is_heading`, `side_slip`,
/// `hovers`, `turns_on_spot`, `points_up`, `heading_without_mag` (bools) and `recommended` (an
/// estimator name).
#[pyfunction]
fn vehicle_kind<'py>(py: Python<'py>, vehicle: &str) -> PyResult<Bound<'py, PyDict>> {
    let v = vehicle_of(vehicle)?;
    let b = v.behaviour();
    let d = PyDict::new(py);
    d.set_item("name", v.name())?;
    for (key, yes) in [
        ("course_is_heading", b.course_is_heading),
        ("side_slip", b.side_slip),
        ("hovers", b.hovers),
        ("turns_on_spot", b.turns_on_spot),
        ("points_up", b.points_up),
        ("heading_without_mag", b.heading_without_mag),
    ] {
        d.set_item(key, yes)?;
    }
    d.set_item("recommended", b.recommended)?;
    Ok(d)
}

pub fn register(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_function(wrap_pyfunction!(vehicle_preset, m)?)?;
    m.add_function(wrap_pyfunction!(vehicle_kind, m)?)?;
    m.add("VEHICLES", Vehicle::ALL.iter().map(|(n, _)| *n).collect::<Vec<_>>())?;
    m.add_class::<EstimatorState>()?;
    let aliases = PyDict::new(m.py());
    for (alias, v) in Vehicle::ALIASES {
        aliases.set_item(alias, v.name())?;
    }
    m.add("VEHICLE_ALIASES", aliases)?;
    m.add_class::<PyEkf>()?;
    m.add_class::<PyMpo>()?;
    let fl = PyDict::new(m.py());
    use mpo_ahrs_core::flags as f;
    for (name, bit) in [
        ("ACCEL_USED", f::ACCEL_USED),
        ("ACCEL_REJECTED", f::ACCEL_REJECTED),
        ("ACCEL_GATED", f::ACCEL_GATED),
        ("MAG_USED", f::MAG_USED),
        ("MAG_GATED", f::MAG_GATED),
        ("COURSE_USED", f::COURSE_USED),
        ("COURSE_GATED", f::COURSE_GATED),
        ("PITCH_SATURATED", f::PITCH_SATURATED),
        ("HEADING_UNINITIALISED", f::HEADING_UNINITIALISED),
        ("ACCEL_COMPENSATED", f::ACCEL_COMPENSATED),
        ("GAIN_FAILED", f::GAIN_FAILED),
        ("NOT_INITIALISED", f::NOT_INITIALISED),
        ("GPS_ACCEL_USED", f::GPS_ACCEL_USED),
        ("GPS_ACCEL_GATED", f::GPS_ACCEL_GATED),
        ("IMU_GAP", f::IMU_GAP),
        ("MAG_INCONSISTENT", f::MAG_INCONSISTENT),
        ("GPS_REJECTED", f::GPS_REJECTED),
    ] {
        fl.set_item(name, bit)?;
    }
    m.add("FLAGS", fl)?;
    register_error_state(m)?;
    Ok(())
}

// ---------------------------------------------------------------------------------------------
// Error-state (multiplicative quaternion) estimators: ESKF and ESMPO (issue 7).

settings_table!(
    DISTURBANCE_NAMES, set_disturbance, disturbance_to_dict, DisturbanceSettings,
    [rest_detection, rest_gyro, rest_accel, rest_time, rest_filter_tau, rest_bias_noise, accel_recover_time],
    set_mag_gate, mag_gate_to_dict
);

settings_table!(
    ES_NAMES, set_es, es_to_dict, EsSettings,
    [accel_lp_tau, accel_lp_order, mag_vector, gate_timeout, output_lead, max_imu_gap],
    |s: &mut EsSettings, k: &str, v: &Bound<'_, PyAny>| {
        if set_noise(&mut s.noise, k, v)? || set_disturbance(&mut s.disturbance, k, v)? {
            Ok(true)
        } else {
            set_aiding(&mut s.aiding, k, v)
        }
    },
    |d: &Bound<'_, PyDict>, s: &EsSettings| {
        noise_to_dict(d, &s.noise)?;
        disturbance_to_dict(d, &s.disturbance)?;
        aiding_to_dict(d, &s.aiding)
    }
);

fn es_names() -> Vec<&'static str> {
    NOISE_NAMES.iter().chain(ES_NAMES).chain(DISTURBANCE_NAMES).chain(MAG_GATE_NAMES).copied().chain(aiding_names()).collect()
}

estimator_class!(
    /// Error-state (multiplicative quaternion) Kalman filter: all attitudes, gravity-direction
    /// and heading-only magnetometer updates, rest detection, acceleration and magnetic
    /// disturbance rejection. Keyword settings (SI units: rad, rad/s, m/s^2, m/s, s) are listed
    /// by `setting_names()`; `sigma` is the roll/pitch/yaw one-sigma of the error covariance.
    PyEskf, "ESKF", Eskf, EsSettings, Eskf::new, set_es, es_to_dict, es_names(), no_stats
);

/// The MPO settings proper; the gain policy is parsed by the Euler-angle MPO's own setter.
fn set_esmpo_special(s: &mut EsmpoSettings, key: &str, v: &Bound<'_, PyAny>) -> PyResult<bool> {
    match key {
        "gain_policy" | "gain_param" => {
            let mut m = MpoSettings { policy: s.policy, ..Default::default() };
            set_mpo_special(&mut m, key, v)?;
            s.policy = m.policy;
            Ok(true)
        }
        _ => set_es(&mut s.filter, key, v),
    }
}

fn esmpo_special_to_dict(d: &Bound<'_, PyDict>, s: &EsmpoSettings) -> PyResult<()> {
    let m = PyDict::new(d.py());
    mpo_special_to_dict(&m, &MpoSettings { policy: s.policy, ..Default::default() })?;
    for k in ["gain_policy", "gain_param"] {
        d.set_item(k, m.get_item(k)?)?;
    }
    es_to_dict(d, &s.filter)
}

settings_table!(
    ESMPO_NAMES, set_esmpo, esmpo_to_dict, EsmpoSettings, [horizon, terms, alpha, q_scale, rest_tau],
    set_esmpo_special, esmpo_special_to_dict
);

fn esmpo_stats<'py>(py: Python<'py>, e: &Esmpo) -> PyResult<Bound<'py, PyDict>> {
    gain_stats(py, e.correction().stats())
}

estimator_class!(
    /// Error-state Model Predictive Observer: the ESKF's model and measurements with the
    /// Kautz/LQR MPO gain (`horizon` T_p s, `terms` N, `alpha` 1/s, `q_scale`, `gain_policy`,
    /// `gain_param`); `stats()` counts gain computations and failures.
    PyEsmpo, "ESMPO", Esmpo, EsmpoSettings, Esmpo::new, set_esmpo, esmpo_to_dict,
    ESMPO_NAMES.iter().copied().chain(["gain_policy", "gain_param"]).chain(es_names()).collect(),
    esmpo_stats
);

/// Rauch-Tung-Striebel smoothing of a whole log with the settings of `eskf` (its streaming state
/// is neither used nor changed): the arrays as for `process`, one row per IMU sample, and
/// `segment`, the IMU samples between the copies of the filter the backward pass starts from
/// (0: the square root of their number).
#[pyfunction]
#[pyo3(signature = (eskf, t_imu, imu, t_mag=None, mag=None, t_gps=None, gps=None, segment=0))]
#[allow(clippy::too_many_arguments)]
fn eskf_smooth<'py>(
    py: Python<'py>,
    eskf: PyRef<'py, PyEskf>,
    t_imu: PyReadonlyArray1<'py, f64>,
    imu: PyReadonlyArray2<'py, f64>,
    t_mag: Arr1<'py>,
    mag: Arr2<'py>,
    t_gps: Arr1<'py>,
    gps: Arr2<'py>,
    segment: usize,
) -> PyResult<Bound<'py, PyDict>> {
    let settings = eskf.settings;
    let mut result = Ok(());
    let d = process_with(py, &mut Clock::new(), t_imu, imu, t_mag, mag, t_gps, gps, |s, out| {
        let mut rows = vec![Output::default(); s.t_imu.len()];
        result = smooth(settings, s, segment, &mut rows).map(|_| ());
        for (k, o) in rows.iter().enumerate() {
            out.store(k, o);
        }
    })?;
    result.map_err(|e| PyValueError::new_err(format!("invalid ESKF settings: {e}")))?;
    Ok(d)
}

/// Adds the error-state classes and their status flags to the module (after `FLAGS` exists).
fn register_error_state(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_class::<PyEskf>()?;
    m.add_function(wrap_pyfunction!(eskf_smooth, m)?)?;
    m.add_class::<PyEsmpo>()?;
    let fl = m.getattr("FLAGS")?;
    for (name, bit) in [("REST", flags::REST), ("MAG_DISTURBED", flags::MAG_DISTURBED), ("MAG_NEW_FIELD", flags::MAG_NEW_FIELD)] {
        fl.set_item(name, bit)?;
    }
    Ok(())
}
