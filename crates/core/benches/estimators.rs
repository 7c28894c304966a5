//! Estimator speed: the cost of one filter step and of a whole one-minute 100 Hz run.
//!
//!     cargo bench -p mpo-ahrs-core --bench estimators
//!
//! Input is synthesised here (no I/O): a sensor that rolls, pitches and turns one full circle per
//! minute, with gyro bias and noise, gyro + accelerometer + magnetometer at 100 Hz. The motion is
//! periodic over the minute, so the step benchmarks can cycle through the same samples for as
//! long as criterion wants, with time still increasing. One function per estimator group: each
//! estimator adds its own `fn <name>_benches(c: &mut Criterion<ThreadCpuTime>)` and lists it in
//! `criterion_group!` at the bottom (groups `ekf`, `eskf`, `mpo`; `-- eskf/` runs one group).
//! Measurement times are short so that the whole bench stays under about a minute.
//!
//! In single precision (the core's feature `f32`, without the MPOs, whose gain design is f64
//! only) the same benches run with the groups named `ekf-f32`, `eskf-f32`:
//!
//!     cargo bench -p mpo-ahrs-core --no-default-features --features f32 --bench estimators
//!
//! Times are the benchmark thread's CPU time (`CLOCK_THREAD_CPUTIME_ID`), not wall-clock: on a
//! machine shared with other jobs (or a VM whose host steals cycles) wall-clock medians of this
//! single-threaded code swing by tens of percent between runs, while on an idle machine the two
//! agree.

use std::hint::black_box;
use std::time::Duration;

use criterion::measurement::{Measurement, ValueFormatter};
use criterion::{criterion_group, criterion_main, BenchmarkGroup, Criterion, Throughput};
use mpo_ahrs_core::driver::{run, Estimator, Output, Streams};
use mpo_ahrs_core::filter::euler::ekf::{Ekf, EkfSettings};
use mpo_ahrs_core::math::real::{consts::TAU, SINGLE};
use mpo_ahrs_core::math::rotation::{dcm_from_euler, Euler};
use mpo_ahrs_core::Real;
use nalgebra::Vector3;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// Sample interval, s (100 Hz).
const DT: Real = 0.01;
/// One minute at 100 Hz; the synthetic motion has exactly this period.
const MINUTE: usize = 6000;

/// Synthetic sensor data: IMU rows (gyro rad/s, specific force m/s^2, FRD) and magnetometer
/// rows (uT), one of each per sample.
struct Synthetic {
    t: Vec<Real>,
    imu: Vec<[Real; 6]>,
    mag: Vec<[Real; 3]>,
}

impl Synthetic {
    /// `n` samples at 100 Hz of Euler angles roll = 0.2 sin(2π t/20), pitch = 0.1 sin(2π t/30),
    /// yaw = 2π t/60 (all periodic over 60 s), plus gyro bias and uniform noise.
    fn new(n: usize, seed: u64) -> Self {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let g_n = Vector3::new(0.0, 0.0, 9.80665);
        let m_n = Vector3::new(26.4, 2.7, 39.9);
        let bias = Vector3::new(0.004, -0.003, 0.002);
        let mut noise = |s: Real| Vector3::new(rng.gen_range(-s..s), rng.gen_range(-s..s), rng.gen_range(-s..s));
        let (mut t, mut imu, mut mag) = (Vec::with_capacity(n), Vec::with_capacity(n), Vec::with_capacity(n));
        for k in 0..n {
            let tk = k as Real * DT;
            let (wr, wp, wy) = (TAU / 20.0, TAU / 30.0, TAU / 60.0);
            let (roll, pitch, yaw) = (0.2 * (wr * tk).sin(), 0.1 * (wp * tk).sin(), wy * tk);
            let (droll, dpitch, dyaw) = (0.2 * wr * (wr * tk).cos(), 0.1 * wp * (wp * tk).cos(), wy);
            // Body rates from Euler rates (inverse of the paper's (4)).
            let (sf, cf, st, ct) = (roll.sin(), roll.cos(), pitch.sin(), pitch.cos());
            let w = Vector3::new(droll - dyaw * st, dpitch * cf + dyaw * sf * ct, -dpitch * sf + dyaw * cf * ct);
            let c_nb = dcm_from_euler(&Euler::new(roll, pitch, yaw)).transpose();
            let gyro = w + bias + noise(0.005);
            let f = -(c_nb * g_n) + noise(0.05);
            let m = c_nb * m_n + noise(0.3);
            t.push(tk);
            imu.push([gyro[0], gyro[1], gyro[2], f[0], f[1], f[2]]);
            mag.push([m[0], m[1], m[2]]);
        }
        Self { t, imu, mag }
    }

    fn streams(&self, with_mag: bool) -> Streams<'_> {
        let (t_mag, mag): (&[Real], &[[Real; 3]]) = if with_mag { (&self.t, &self.mag) } else { (&[], &[]) };
        Streams { t_imu: &self.t, imu: &self.imu, t_mag, mag, t_gps: &[], gps: &[] }
    }
}

/// CPU time of the calling thread, ns.
#[cfg(target_os = "linux")]
fn thread_cpu_ns() -> u64 {
    #[repr(C)]
    struct Timespec {
        tv_sec: i64,
        tv_nsec: i64,
    }
    extern "C" {
        fn clock_gettime(clock: i32, ts: *mut Timespec) -> i32;
    }
    const CLOCK_THREAD_CPUTIME_ID: i32 = 3;
    let mut ts = Timespec { tv_sec: 0, tv_nsec: 0 };
    // SAFETY: a valid clock id and a valid out-pointer; the C library is linked by std.
    let rc = unsafe { clock_gettime(CLOCK_THREAD_CPUTIME_ID, &mut ts) };
    assert_eq!(rc, 0, "clock_gettime(CLOCK_THREAD_CPUTIME_ID) failed");
    ts.tv_sec as u64 * 1_000_000_000 + ts.tv_nsec as u64
}

/// Elsewhere: wall-clock time since the first call, ns.
#[cfg(not(target_os = "linux"))]
fn thread_cpu_ns() -> u64 {
    static START: std::sync::OnceLock<std::time::Instant> = std::sync::OnceLock::new();
    START.get_or_init(std::time::Instant::now).elapsed().as_nanos() as u64
}

/// Criterion measurement of the benchmark thread's CPU time.
struct ThreadCpuTime;

impl Measurement for ThreadCpuTime {
    type Intermediate = u64;
    type Value = u64;
    fn start(&self) -> u64 {
        thread_cpu_ns()
    }
    fn end(&self, start: u64) -> u64 {
        thread_cpu_ns() - start
    }
    fn add(&self, a: &u64, b: &u64) -> u64 {
        a + b
    }
    fn zero(&self) -> u64 {
        0
    }
    fn to_f64(&self, v: &u64) -> f64 {
        *v as f64
    }
    fn formatter(&self) -> &dyn ValueFormatter {
        &NanosFormatter
    }
}

/// Formats nanoseconds as criterion does for wall-clock time; throughput in elements/s.
struct NanosFormatter;

impl ValueFormatter for NanosFormatter {
    fn scale_values(&self, ns: f64, values: &mut [f64]) -> &'static str {
        let (factor, unit) = match ns {
            x if x < 1e3 => (1.0, "ns"),
            x if x < 1e6 => (1e-3, "µs"),
            x if x < 1e9 => (1e-6, "ms"),
            _ => (1e-9, "s"),
        };
        values.iter_mut().for_each(|v| *v *= factor);
        unit
    }

    fn scale_throughputs(&self, ns: f64, throughput: &Throughput, values: &mut [f64]) -> &'static str {
        let per_iter = match *throughput {
            Throughput::Elements(n) | Throughput::Bytes(n) | Throughput::BytesDecimal(n) => n as f64,
        };
        let (div, unit) = match per_iter * 1e9 / ns {
            r if r < 1e3 => (1.0, "elem/s"),
            r if r < 1e6 => (1e3, "Kelem/s"),
            _ => (1e6, "Melem/s"),
        };
        values.iter_mut().for_each(|v| *v = per_iter * 1e9 / *v / div);
        unit
    }

    fn scale_for_machines(&self, _values: &mut [f64]) -> &'static str {
        "ns"
    }
}

type Group<'a> = BenchmarkGroup<'a, ThreadCpuTime>;

fn configure(group: &mut Group<'_>) {
    group.warm_up_time(Duration::from_millis(500));
    group.measurement_time(Duration::from_secs(3));
    group.sample_size(20);
}

/// Benchmarks one step (one IMU + one magnetometer sample, then the output row the driver
/// takes) of an estimator that has been running on the synthetic minute: a copy of it runs
/// through the second minute, then the next copy, and so on (only the steps are timed). Time
/// thus stays within the second minute, where f32 too resolves the sample interval finely.
fn bench_step<E: Estimator + Clone>(group: &mut Group<'_>, name: &str, mut est: E, data: &Synthetic, with_mag: bool) {
    let n = data.t.len();
    let mut out = vec![Output::default(); n];
    run(&mut est, &data.streams(with_mag), &mut out);
    group.throughput(Throughput::Elements(1));
    group.bench_function(name, |b| {
        b.iter_custom(|iters| {
            let (mut ns, mut left) = (0, iters);
            while left > 0 {
                let mut e = est.clone();
                let steps = left.min(n as u64) as usize;
                let start = thread_cpu_ns();
                for (i, r) in data.imu[..steps].iter().enumerate() {
                    let t = (n + i) as Real * DT;
                    e.update_imu(t, &Vector3::new(r[0], r[1], r[2]), &Vector3::new(r[3], r[4], r[5]));
                    if with_mag {
                        e.update_mag(t, &Vector3::from(data.mag[i]));
                    }
                    black_box(e.take_output());
                }
                ns += thread_cpu_ns() - start;
                left -= steps as u64;
            }
            ns
        })
    });
}

/// A group's name: the estimator's, with `-f32` in single precision.
fn group_name(estimator: &str) -> String {
    if SINGLE { format!("{estimator}-f32") } else { estimator.to_string() }
}

/// Benchmarks `driver::run` over the whole minute from a fresh estimator made by `make`.
fn bench_run<E: Estimator>(group: &mut Group<'_>, name: &str, make: impl Fn() -> E, data: &Synthetic, with_mag: bool) {
    let streams = data.streams(with_mag);
    let mut out = vec![Output::default(); data.t.len()];
    group.throughput(Throughput::Elements(data.t.len() as u64));
    group.bench_function(name, |b| {
        b.iter(|| {
            let mut est = make();
            run(&mut est, black_box(&streams), &mut out);
            black_box(&out);
        })
    });
}

fn ekf_benches(c: &mut Criterion<ThreadCpuTime>) {
    let data = Synthetic::new(MINUTE, 1);
    let bias = EkfSettings::default();
    let mut no_bias = bias;
    no_bias.noise.gyro_bias = false;
    let mut group = c.benchmark_group(group_name("ekf"));
    configure(&mut group);
    bench_step(&mut group, "step 9D bias (imu+mag+output)", Ekf::new(bias).unwrap(), &data, true);
    bench_step(&mut group, "step 6D bias (imu+output)", Ekf::new(bias).unwrap(), &data, false);
    bench_run(&mut group, "run 1 min 100 Hz 9D bias", || Ekf::new(bias).unwrap(), &data, true);
    bench_run(&mut group, "run 1 min 100 Hz 9D no bias", || Ekf::new(no_bias).unwrap(), &data, true);
    bench_run(&mut group, "run 1 min 100 Hz 6D bias", || Ekf::new(bias).unwrap(), &data, false);
    group.finish();
}

/// The error-state Kalman filter with its default settings (bias states, rest detection,
/// disturbance rejection): the same steps and runs as the EKF's.
fn eskf_benches(c: &mut Criterion<ThreadCpuTime>) {
    use mpo_ahrs_core::filter::error_state::{eskf::Eskf, EsSettings};

    let data = Synthetic::new(MINUTE, 3);
    let s = EsSettings::default();
    let mut group = c.benchmark_group(group_name("eskf"));
    configure(&mut group);
    bench_step(&mut group, "step 9D bias (imu+mag+output)", Eskf::new(s).unwrap(), &data, true);
    bench_step(&mut group, "step 6D bias (imu+output)", Eskf::new(s).unwrap(), &data, false);
    bench_run(&mut group, "run 1 min 100 Hz 9D bias", || Eskf::new(s).unwrap(), &data, true);
    bench_run(&mut group, "run 1 min 100 Hz 6D bias", || Eskf::new(s).unwrap(), &data, false);
    group.finish();
}

/// The MPO: one gain computation on the AHRS linearisation (6 states, 3 measurements) and one
/// observer step with the gain recomputed at every step, for the paper's horizons and terms;
/// and one step with the default on-change policy.
#[cfg(feature = "design")]
fn mpo_benches(c: &mut Criterion<ThreadCpuTime>) {
    use mpo_ahrs_core::math::kinematics::linearisation;
    use mpo_ahrs_core::observer::mpc::{MpcDesign, ObserverWorkspace};
    use mpo_ahrs_core::filter::euler::mpo::{Mpo, MpoSettings};
    use mpo_ahrs_core::observer::design::GainPolicy;
    use mpo_ahrs_core::math::rotation::Euler;
    use nalgebra::DMatrix;

    let data = Synthetic::new(MINUTE, 2);
    let s = MpoSettings::default();
    let (em, j, _) = linearisation(&Euler::new(0.2, -0.1, 1.0), &Vector3::new(0.1, -0.05, 0.3));
    let mut f = DMatrix::zeros(6, 6);
    let mut h = DMatrix::zeros(3, 6);
    for r in 0..3 {
        h[(r, r)] = 1.0;
        for q in 0..3 {
            f[(r, q)] = j[(r, q)];
            f[(r, q + 3)] = -em[(r, q)];
        }
    }
    let qa = em * em.transpose() * (s.filter.noise.gyro_noise * s.filter.noise.gyro_noise * s.q_scale);
    let mut qm = DMatrix::zeros(6, 6);
    for r in 0..3 {
        for q in 0..3 {
            qm[(r, q)] = qa[(r, q)];
        }
        qm[(r + 3, r + 3)] = (s.filter.noise.bias_walk * s.filter.noise.bias_walk).max(1e-14) * s.q_scale;
    }
    let rm = DMatrix::from_diagonal(&nalgebra::DVector::from_vec(vec![
        s.filter.noise.tilt_noise.powi(2),
        s.filter.noise.tilt_noise.powi(2),
        s.filter.noise.heading_noise.powi(2),
    ]));
    let mut group = c.benchmark_group("mpo");
    configure(&mut group);
    for (horizon, terms) in [(2.0, 5), (2.0, 10), (4.0, 5), (4.0, 10)] {
        let design = MpcDesign { horizon, terms, alpha: s.alpha, poles: mpo_ahrs_core::observer::mpc::PoleChoice::Lqr };
        let mut ws = ObserverWorkspace::new(6, 3, terms);
        group.throughput(Throughput::Elements(1));
        group.bench_function(format!("gain Tp={horizon} N={terms}"), |b| {
            b.iter(|| black_box(ws.gain(&design, &f, &h, &qm, &rm).is_ok()))
        });
        let every = MpoSettings { horizon, terms, policy: GainPolicy::EveryStep, ..s };
        bench_step(&mut group, &format!("step every-step Tp={horizon} N={terms}"), Mpo::new(every).unwrap(), &data, true);
    }
    bench_step(&mut group, "step on-change 0.05 Tp=2 N=5", Mpo::new(s).unwrap(), &data, true);
    group.finish();
}

#[cfg(feature = "design")]
criterion_group! {
    name = benches;
    config = Criterion::default().with_measurement(ThreadCpuTime);
    targets = ekf_benches, eskf_benches, mpo_benches
}
#[cfg(not(feature = "design"))]
criterion_group! {
    name = benches;
    config = Criterion::default().with_measurement(ThreadCpuTime);
    targets = ekf_benches, eskf_benches
}
criterion_main!(benches);
