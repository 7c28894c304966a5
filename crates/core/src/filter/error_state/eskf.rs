//! The error-state Kalman filter: the shell of [`super`] with a covariance-based correction.

use crate::math::real::Real;
use nalgebra::{Matrix3, Matrix3x6, Matrix6, Vector3, Vector6};

use super::{ErrorStateFilter, EsCorrection, EsSettings, BIAS, HEADING, MAX_HEADING_VAR};
use crate::filter::kalman::{forget_heading, vector_update};

/// The tilt states `φ_N, φ_E` come first.
const TILT_STATES: usize = 2;

/// The error-state Kalman filter.
pub type Eskf = ErrorStateFilter<KalmanCorrection>;

impl Eskf {
    pub fn new(settings: EsSettings) -> Result<Self, &'static str> {
        ErrorStateFilter::with_correction(settings, KalmanCorrection { p: Matrix6::zeros() })
    }
}

/// The error-state transition over `dt` at the attitude `c_bn` (before the step):
/// `Φ = [[I, −C dt], [0, I]]`.
pub(crate) fn transition(c_bn: &Matrix3<Real>, dt: Real) -> Matrix6<Real> {
    let mut phi = Matrix6::identity();
    phi.fixed_view_mut::<3, 3>(0, 3).copy_from(&(-c_bn * dt));
    phi
}

/// The covariance `p` carried over `dt` at the attitude `c_bn`: `Φ P Φᵀ + Q_d` ([`transition`],
/// `Q_d = blkdiag(σ_g² dt I, σ_b² dt I)`), done blockwise, with the heading variance capped.
pub(crate) fn propagate_covariance(p: &Matrix6<Real>, s: &EsSettings, c_bn: &Matrix3<Real>, dt: Real) -> Matrix6<Real> {
    let g = -c_bn * dt;
    let paa = p.fixed_view::<3, 3>(0, 0).into_owned();
    let pab = p.fixed_view::<3, 3>(0, 3).into_owned();
    let pbb = p.fixed_view::<3, 3>(3, 3).into_owned();
    let top = pab + g * pbb;
    let mut new_paa = paa + g * pab.transpose() + top * g.transpose();
    new_paa = (new_paa + new_paa.transpose()) * 0.5;
    let qa = s.noise.gyro_noise * s.noise.gyro_noise * dt;
    for i in 0..3 {
        new_paa[(i, i)] += qa;
    }
    new_paa[(HEADING, HEADING)] = new_paa[(HEADING, HEADING)].min(MAX_HEADING_VAR);
    let mut out = *p;
    out.fixed_view_mut::<3, 3>(0, 0).copy_from(&new_paa);
    out.fixed_view_mut::<3, 3>(0, 3).copy_from(&top);
    out.fixed_view_mut::<3, 3>(3, 0).copy_from(&top.transpose());
    if s.noise.gyro_bias {
        let qb = s.noise.bias_walk * s.noise.bias_walk * dt;
        for i in 3..6 {
            out[(i, i)] += qb;
        }
    }
    out
}

/// The error-state covariance and its updates.
#[derive(Clone, Copy, Debug)]
pub struct KalmanCorrection {
    p: Matrix6<Real>,
}

impl EsCorrection for KalmanCorrection {
    fn init(&mut self, _s: &EsSettings, p0: &Matrix6<Real>) {
        self.p = *p0;
    }

    fn reset_heading(&mut self, var: Real) {
        forget_heading(&mut self.p, var);
    }

    fn set_heading_observed(&mut self, _observed: bool) {}

    fn predict(&mut self, s: &EsSettings, c_bn: &Matrix3<Real>, dt: Real) -> u32 {
        self.p = propagate_covariance(&self.p, s, c_bn, dt);
        0
    }

    fn covariance(&self) -> &Matrix6<Real> {
        &self.p
    }

    fn scalar(&mut self, _s: &EsSettings, _c: &Matrix3<Real>, i: usize, nu: Real, r: Real, _dt: Real) -> Vector6<Real> {
        let s_inv = 1.0 / (self.p[(i, i)] + r);
        let k: Vector6<Real> = self.p.column(i) * s_inv;
        // P − K S Kᵀ = P − c cᵀ / S (c the column i), symmetric by construction, in place.
        let c: Vector6<Real> = self.p.column(i).into_owned();
        self.p.ger(-s_inv, &c, &c, 1.0);
        k * nu
    }

    fn heading(&mut self, _s: &EsSettings, c_bn: &Matrix3<Real>, h: &Vector3<Real>, nu: Real, r: Real, _dt: Real) -> Vector6<Real> {
        // c = P hᵀ over the attitude columns, S = h P hᵀ + r with the full row.
        let c: Vector6<Real> = self.p.fixed_columns::<3>(0) * h;
        let s = h.dot(&c.fixed_rows::<3>(0)) + r;
        let mut k = c / s;
        // No tilt correction, and of the bias only the component about the vertical (body axes
        // `Cᵀ e3`), the one that drives the heading; a wrong heading then cannot reach the tilt
        // through the bias either.
        k[0] = 0.0;
        k[1] = 0.0;
        let up = c_bn.row(2).transpose();
        let kb = Vector3::new(k[3], k[4], k[5]);
        k.fixed_rows_mut::<3>(BIAS).copy_from(&(up * up.dot(&kb)));
        // Joseph form, the gain being no longer the optimal one:
        // (I − K h) P (I − K h)ᵀ + K r Kᵀ = P − K cᵀ − c Kᵀ + S K Kᵀ = P + K (S K − c)ᵀ − c Kᵀ,
        // in one pass in place. With the tilt gains zero the terms with `k[0]` or `k[1]` vanish
        // (the tilt block keeps its value), so they are not formed.
        let u = k * s - c;
        for col in 0..6 {
            for row in 0..6 {
                match (row < TILT_STATES, col < TILT_STATES) {
                    (true, true) => {}
                    (true, false) => self.p[(row, col)] -= c[row] * k[col],
                    (false, true) => self.p[(row, col)] += k[row] * u[col],
                    (false, false) => self.p[(row, col)] += k[row] * u[col] - c[row] * k[col],
                }
            }
        }
        k * nu
    }

    fn vector(&mut self, _s: &EsSettings, _c: &Matrix3<Real>, h: &Matrix3x6<Real>, nu: &Vector3<Real>, r: Real, _dt: Real) -> Option<Vector6<Real>> {
        vector_update(&mut self.p, h, nu, r)
    }

    fn fresh(&self) -> Self {
        Self { p: Matrix6::zeros() }
    }

    fn same_settings(&self, _other: &Self) -> bool {
        true
    }
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use crate::filter::error_state::*;
    use crate::driver::{run, Streams};
    use crate::math::rotation::{euler_from_quat, quat_angle_between, quat_log};
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    /// Box-Muller normal sample.
    pub fn normal<R: Rng>(rng: &mut R) -> Real {
        let u1: Real = rng.gen_range(Real::EPSILON..1.0);
        let u2: Real = rng.gen();
        (-2.0 * u1.ln()).sqrt() * (2.0 * crate::math::real::consts::PI * u2).cos()
    }

    pub struct Run {
        pub t: Vec<Real>,
        pub imu: Vec<[Real; 6]>,
        pub mag: Vec<[Real; 3]>,
        pub truth: Vec<Quaternion<Real>>,
    }

    pub const FIELD: [Real; 3] = [20.0, 0.0, 45.0];

    /// Tumbling through every attitude (pitch through ±90° many times) at up to ~3 rad/s,
    /// with 8 s still periods ending every `rest_every` s (0: never), a gyro bias and sensor noise.
    pub fn tumbling(n: usize, dt: Real, bias: Vector3<Real>, rest_every: Real, seed: u64) -> Run {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let g = Vector3::new(0.0, 0.0, 9.80665);
        let m_n = Vector3::from(FIELD);
        let mut q = quat_from_euler(&Euler::new(0.3, -0.2, 1.0));
        let mut run = Run { t: vec![], imu: vec![], mag: vec![], truth: vec![] };
        for k in 0..n {
            let tk = k as Real * dt;
            let still = rest_every > 0.0 && (tk % rest_every) > rest_every - 8.0;
            let w = if still {
                Vector3::zeros()
            } else {
                Vector3::new(1.5 * (0.9 * tk).sin() + 0.5, 2.0 * (0.37 * tk).cos(), 1.2 * (0.23 * tk).sin())
            };
            if k > 0 {
                q = propagate_quat(&q, &w, dt);
            }
            let cnb = dcm_from_quat(&q).transpose();
            let noise = |rng: &mut ChaCha8Rng, s: Real| Vector3::new(normal(rng) * s, normal(rng) * s, normal(rng) * s);
            let wg = w + bias + noise(&mut rng, 0.005);
            let fa = -(cnb * g) + noise(&mut rng, 0.05);
            let mm = cnb * m_n + noise(&mut rng, 0.3);
            run.t.push(tk);
            run.imu.push([wg[0], wg[1], wg[2], fa[0], fa[1], fa[2]]);
            run.mag.push([mm[0], mm[1], mm[2]]);
            run.truth.push(q);
        }
        run
    }

    pub fn rms(out: &[Output], truth: &[Quaternion<Real>], from: usize, what: fn(&Quaternion<Real>, &Quaternion<Real>) -> Real) -> Real {
        let s: Real = out[from..].iter().zip(&truth[from..]).map(|(o, q)| what(&crate::driver::output_quat(o), q).powi(2)).sum();
        (s / (out.len() - from) as Real).sqrt()
    }

    /// Inclination error (rad): the angle between the estimated and true vertical in body axes.
    pub fn inclination(a: &Quaternion<Real>, b: &Quaternion<Real>) -> Real {
        let za = dcm_from_quat(a).row(2).transpose();
        let zb = dcm_from_quat(b).row(2).transpose();
        atan2(za.cross(&zb).norm(), za.dot(&zb))
    }

    pub fn run_on<E: Estimator>(est: &mut E, r: &Run, mag: bool) -> Vec<Output> {
        let mut out = vec![Output::default(); r.t.len()];
        let (tm, mg): (&[Real], &[[Real; 3]]) = if mag { (&r.t, &r.mag) } else { (&[], &[]) };
        run(est, &Streams { t_imu: &r.t, imu: &r.imu, t_mag: tm, mag: mg, t_gps: &[], gps: &[] }, &mut out);
        out
    }

    /// The final one-sigma roll, pitch, yaw of `make()` on a still, level sensor with a
    /// magnetometer, both at `hz` for 60 s.
    fn still_sigma<E: Estimator>(hz: Real, make: impl Fn() -> E) -> [Real; 3] {
        let n = (60.0 * hz) as usize;
        let t: Vec<Real> = (0..n).map(|k| k as Real / hz).collect();
        let imu = vec![[0.0, 0.0, 0.0, 0.0, 0.0, -9.80665]; n];
        let mag = vec![FIELD; n];
        let mut out = vec![Output::default(); n];
        run(&mut make(), &Streams { t_imu: &t, imu: &imu, t_mag: &t, mag: &mag, t_gps: &[], gps: &[] }, &mut out);
        out.last().unwrap().sigma
    }

    /// Noise densities: the uncertainty a still sensor settles at is set by the information per
    /// second, the same at 50, 100 and 1000 Hz (with per-sample noise the steady-state sigma of a
    /// measured angle goes as the fourth root of the interval: 0.56 times the 100 Hz one at 1 kHz),
    /// for the Euler EKF and the ESKF (whose gyro at rest measures the bias, `rest_bias_noise`).
    #[test]
    fn heading_update_equals_the_full_joseph_form() {
        // The Joseph update over all 36 entries, the terms of the zero tilt gains included: the
        // update that leaves them out must give the same covariance, bit for bit.
        let mut rng = ChaCha8Rng::seed_from_u64(22);
        let s = EsSettings::default();
        for _ in 0..2000 {
            let a = Matrix6::from_fn(|_, _| normal(&mut rng));
            let p0 = a * a.transpose() * 1e-3 + Matrix6::identity() * 1e-6;
            let c_bn = dcm_from_quat(&quat_from_euler(&Euler::new(
                rng.gen_range(-3.1..3.1),
                rng.gen_range(-1.5..1.5),
                rng.gen_range(-3.1..3.1),
            )));
            let h = Vector3::new(normal(&mut rng), normal(&mut rng), 1.0);
            let (nu, r) = (normal(&mut rng) * 0.1, rng.gen_range(1e-4..1.0));
            let mut kc = KalmanCorrection { p: p0 };
            let dx = kc.heading(&s, &c_bn, &h, nu, r, 0.01);
            // The same gain, then every entry of (I − K h) P (I − K h)ᵀ + K r Kᵀ in one pass.
            let c: Vector6<Real> = p0.fixed_columns::<3>(0) * h;
            let sv = h.dot(&c.fixed_rows::<3>(0)) + r;
            let mut k = c / sv;
            k[0] = 0.0;
            k[1] = 0.0;
            let up = c_bn.row(2).transpose();
            let kb = Vector3::new(k[3], k[4], k[5]);
            k.fixed_rows_mut::<3>(BIAS).copy_from(&(up * up.dot(&kb)));
            let u = k * sv - c;
            let mut p = p0;
            for col in 0..6 {
                for row in 0..6 {
                    p[(row, col)] += k[row] * u[col] - c[row] * k[col];
                }
            }
            assert_eq!(kc.p, p);
            assert_eq!(dx, k * nu);
        }
    }

    #[test]
    fn uncertainty_is_independent_of_the_sample_rate() {
        use crate::filter::euler::ekf::{Ekf, EkfSettings};
        let ekf = || Ekf::new(EkfSettings::default()).unwrap();
        let eskf = || Eskf::new(EsSettings::default()).unwrap();
        let check = |name: &str, at: &dyn Fn(Real) -> [Real; 3]| {
            let base = at(100.0);
            for hz in [50.0, 1000.0] {
                let s = at(hz);
                for i in 0..3 {
                    assert!((s[i] / base[i] - 1.0).abs() < 0.03, "{name} axis {i} at {hz} Hz: {} against {} at 100 Hz", s[i], base[i]);
                }
            }
        };
        check("ekf", &|hz| still_sigma(hz, ekf));
        check("eskf", &|hz| still_sigma(hz, eskf));
    }

    #[test]
    fn tracks_all_attitudes_and_learns_the_bias() {
        let bias = Vector3::new(0.02, -0.015, 0.01);
        let r = tumbling(60_000, 0.01, bias, 0.0, 1);
        assert!(r.truth.iter().any(|q| euler_from_quat(q).pitch.abs() > 1.45), "passes near ±90°");
        let mut f = Eskf::new(EsSettings::default()).unwrap();
        let out = run_on(&mut f, &r, true);
        let err = rms(&out, &r.truth, 20_000, quat_angle_between);
        assert!(err < (1.0 as Real).to_radians(), "rms {} deg", err.to_degrees());
        // The 3 s low-pass of the specific force lags the tumbling a little, which shows in the
        // bias; per-sample levelling (accel_lp_tau = 0) has none of that lag.
        let b = Vector3::from(out.last().unwrap().gyro_bias);
        assert!((b - bias).norm() < 0.004, "bias {b}");
        let out0 = run_on(&mut Eskf::new(EsSettings { accel_lp_tau: 0.0, ..Default::default() }).unwrap(), &r, true);
        let b0 = Vector3::from(out0.last().unwrap().gyro_bias);
        assert!((b0 - bias).norm() < 0.002, "bias {b0}");
        assert!(out.iter().all(|o| o.quat.iter().chain(&o.sigma).all(|v| v.is_finite())));
        // Without bias states the drift stays in the attitude.
        let mut s3 = EsSettings::default();
        s3.noise.gyro_bias = false;
        let mut f3 = Eskf::new(s3).unwrap();
        let out3 = run_on(&mut f3, &r, true);
        assert!(rms(&out3, &r.truth, 20_000, quat_angle_between) > 2.0 * err);
    }

    #[test]
    fn output_lead_compensates_latent_samples() {
        // The filter gets each inertial sample two steps late; leading the output by those two
        // steps at the current rate brings it back onto the truth.
        let dt = 0.01;
        let mut r = tumbling(30_000, dt, Vector3::new(0.01, -0.01, 0.005), 40.0, 3);
        let delay = 2;
        let late: Vec<[Real; 6]> = (0..r.imu.len()).map(|k| r.imu[k.saturating_sub(delay)]).collect();
        r.imu = late;
        let err = |lead: Real| {
            let mut f = Eskf::new(EsSettings { output_lead: lead, ..Default::default() }).unwrap();
            let out = run_on(&mut f, &r, false);
            assert!(out.iter().all(|o| o.quat.iter().chain(&o.euler).all(|v| v.is_finite())));
            (rms(&out, &r.truth, 10_000, inclination), out)
        };
        let (e0, out0) = err(0.0);
        let (e1, out1) = err(delay as Real * dt);
        assert!(e1 < 0.5 * e0, "lead: {} deg, none: {} deg", e1.to_degrees(), e0.to_degrees());
        // The lead changes the output only, not the filter: the same bias, and the led output
        // is the plain one carried ahead by the rate the sample was integrated with (corrected by
        // the bias before this sample's measurement updates).
        for k in [10_000, 20_000, 29_999] {
            assert_eq!(out0[k].gyro_bias, out1[k].gyro_bias);
            let w = Vector3::new(r.imu[k][0], r.imu[k][1], r.imu[k][2]) - Vector3::from(out0[k - 1].gyro_bias);
            let expect = propagate_quat(&crate::driver::output_quat(&out0[k]), &w, delay as Real * dt);
            assert!(quat_angle_between(&crate::driver::output_quat(&out1[k]), &expect) < 1e-12);
        }
        assert!(Eskf::new(EsSettings { output_lead: -0.01, ..Default::default() }).is_err());
    }

    #[test]
    fn covariance_is_consistent_with_the_error() {
        // Normalised estimation error squared of the tilt, averaged: near 2 for a consistent
        // filter (within a factor of a few for a nonlinear one with unmodelled motion).
        // The simulated noise: gyro 0.005 rad/s per 100 Hz sample (density 0.0005 rad/s/√Hz),
        // accelerometer 0.05 m/s² (0.005 rad of direction), field 0.3 µT of 49 µT (0.006 rad).
        let r = tumbling(30_000, 0.01, Vector3::new(0.01, 0.0, -0.01), 0.0, 2);
        let mut s = EsSettings::default();
        // As densities: the per-sample deviations times √0.01 s.
        s.noise = NoiseSettings { tilt_noise: 0.0005, gyro_noise: 0.0005, heading_noise: 0.0006, bias_walk: 1e-6, ..s.noise };
        let mut f = Eskf::new(s).unwrap();
        let mut nees = 0.0;
        let mut n = 0.0;
        for (k, (t, row)) in r.t.iter().zip(&r.imu).enumerate() {
            f.update_imu(*t, &Vector3::new(row[0], row[1], row[2]), &Vector3::new(row[3], row[4], row[5]));
            f.update_mag(*t, &Vector3::from(r.mag[k]));
            if k > 5000 {
                let e = quat_log(&(r.truth[k] * f.quat().conjugate()));
                let p = f.covariance().fixed_view::<2, 2>(0, 0).into_owned();
                let v = nalgebra::Vector2::new(e[0], e[1]);
                nees += (v.transpose() * p.try_inverse().unwrap() * v)[0];
                n += 1.0;
            }
        }
        let nees = nees / n;
        assert!(nees > 0.5 && nees < 8.0, "mean tilt NEES {nees}");
    }
    #[test]
    fn magnetic_disturbance_never_tilts() {
        // A strong field change (a magnet) for 60 s: the tilt must be unaffected and the
        // heading kept by the gyro; afterwards the heading recovers.
        let bias = Vector3::new(0.01, 0.0, 0.0);
        let clean = tumbling(40_000, 0.01, bias, 0.0, 3);
        let mut disturbed = tumbling(40_000, 0.01, bias, 0.0, 3);
        // A magnet fixed in the room: a constant NED field added, 50 % stronger in total.
        let extra = Vector3::new(25.0, -20.0, 10.0);
        for k in 15_000..21_000 {
            let m = Vector3::from(disturbed.mag[k]) + dcm_from_quat(&clean.truth[k]).transpose() * extra;
            disturbed.mag[k] = [m[0], m[1], m[2]];
        }
        let s = EsSettings::default().with_disturbance(|d| d.mag_accept_time = 1e3);
        let out_c = run_on(&mut Eskf::new(s).unwrap(), &clean, true);
        let out_d = run_on(&mut Eskf::new(s).unwrap(), &disturbed, true);
        let incl = |o: &[Output]| rms(&o[15_000..21_000], &clean.truth[15_000..21_000], 0, inclination);
        assert!((incl(&out_d) - incl(&out_c)).abs() < (0.05 as Real).to_radians(), "{} vs {}", incl(&out_d), incl(&out_c));
        let worst = out_d[15_000..21_000].iter().zip(&clean.truth[15_000..21_000]).map(|(o, q)| quat_angle_between(&crate::driver::output_quat(o), q)).fold(0.0, Real::max);
        assert!(worst < (3 as Real).to_radians(), "worst {} deg during the disturbance", worst.to_degrees());
        let flagged = out_d[15_000..21_000].iter().filter(|o| o.flags & flags::MAG_DISTURBED != 0).count();
        assert!(flagged > 5_900, "{flagged} samples flagged");
        // Without the rejection the heading is pulled away.
        let mut s_off = s;
        s_off.disturbance.mag_rejection = false;
        let out_off = run_on(&mut Eskf::new(s_off).unwrap(), &disturbed, true);
        let total = |o: &[Output]| rms(&o[15_000..21_000], &clean.truth[15_000..21_000], 0, quat_angle_between);
        assert!(total(&out_off) > 3.0 * total(&out_d));
        assert!(rms(&out_d, &clean.truth, 30_000, quat_angle_between) < (1 as Real).to_radians());
    }

    #[test]
    fn rest_detection_learns_the_vertical_bias_without_magnetometer() {
        // 6D: the bias about the vertical is invisible to the accelerometer except through
        // rotation; rest periods measure it directly.
        let bias = Vector3::new(0.01, -0.02, 0.03);
        let r = tumbling(40_000, 0.01, bias, 30.0, 4);
        let mut f = Eskf::new(EsSettings::default()).unwrap();
        let out = run_on(&mut f, &r, false);
        let rest = out.iter().filter(|o| o.flags & flags::REST != 0).count();
        assert!(rest > 3000, "{rest} rest samples");
        let b = Vector3::from(out.last().unwrap().gyro_bias);
        assert!((b - bias).norm() < 0.002, "bias {b}");
        assert!(rms(&out, &r.truth, 10_000, inclination) < (0.5 as Real).to_radians());
        // No rest samples in the moving parts.
        let mut f2 = Eskf::new(EsSettings::default()).unwrap();
        let moving = tumbling(5_000, 0.01, bias, 0.0, 4);
        assert!(run_on(&mut f2, &moving, false).iter().all(|o| o.flags & flags::REST == 0));
    }

    #[test]
    fn sustained_acceleration_is_rejected_then_recovered() {
        // A level sensor pushed with 6 m/s² north for 3 s (| |f| − g | = 1.7 m/s², above the
        // bound of 1 m/s²): the tilt must not follow.
        let dt = 0.01;
        let g = 9.80665;
        let mut t = vec![];
        let mut imu = vec![];
        for k in 0..3000 {
            let a = if (1000..1300).contains(&k) { 6.0 } else { 0.0 };
            t.push(k as Real * dt);
            imu.push([0.0, 0.0, 0.0, a, 0.0, -g]);
        }
        let s = EsSettings { accel_lp_tau: 0.0, ..Default::default() }.with_disturbance(|d| d.accel_recover_time = 10.0);
        let mut s_soft = s;
        s_soft.aiding.accel_reject = 1.0;
        let mut f = Eskf::new(s_soft).unwrap();
        let mut out = vec![Output::default(); t.len()];
        run(&mut f, &Streams { t_imu: &t, imu: &imu, t_mag: &[], mag: &[], t_gps: &[], gps: &[] }, &mut out);
        let worst = out.iter().map(|o| o.euler[1].abs()).fold(0.0, Real::max);
        assert!(worst < 1e-9, "pitch {worst}");
        assert!(out[1000..1300].iter().all(|o| o.flags & flags::ACCEL_REJECTED != 0));
        // With a recovery timeout shorter than the push, the accelerometer is used again.
        let mut s_rec = s_soft;
        s_rec.disturbance.accel_recover_time = 1.0;
        let mut f = Eskf::new(s_rec).unwrap();
        run(&mut f, &Streams { t_imu: &t, imu: &imu, t_mag: &[], mag: &[], t_gps: &[], gps: &[] }, &mut out);
        assert!(out[1110..1300].iter().all(|o| o.flags & flags::ACCEL_USED != 0));
        assert!(out[1010..1090].iter().all(|o| o.flags & flags::ACCEL_REJECTED != 0));
    }

    #[test]
    fn chunked_run_equals_single_run() {
        let r = tumbling(4000, 0.01, Vector3::new(0.01, 0.0, 0.0), 10.0, 5);
        let t_mag: Vec<Real> = r.t.iter().step_by(3).map(|x| x + 0.004).collect();
        let mag3: Vec<[Real; 3]> = r.mag.iter().step_by(3).copied().collect();
        let gps_t: Vec<Real> = (0..40).map(|k| k as Real).collect();
        let gps: Vec<[Real; 6]> = gps_t.iter().map(|_| [38.0, 46.0, 1350.0, 5.0, 1.0, 0.0]).collect();
        let st = |a: usize, b: usize, am: usize, bm: usize, ag: usize, bg: usize| Streams {
            t_imu: &r.t[a..b], imu: &r.imu[a..b], t_mag: &t_mag[am..bm], mag: &mag3[am..bm], t_gps: &gps_t[ag..bg], gps: &gps[ag..bg],
        };
        let mut whole = vec![Output::default(); r.t.len()];
        run(&mut Eskf::new(EsSettings::default()).unwrap(), &st(0, r.t.len(), 0, t_mag.len(), 0, gps.len()), &mut whole);
        let mut f = Eskf::new(EsSettings::default()).unwrap();
        let mut parts = Vec::new();
        for w in [0.0, 3.3, 17.0, 17.001, 33.0, 1e9].windows(2) {
            let sel = |ts: &[Real]| (ts.partition_point(|&x| x < w[0]), ts.partition_point(|&x| x < w[1]));
            let ((a, b), (am, bm), (ag, bg)) = (sel(&r.t), sel(&t_mag), sel(&gps_t));
            let mut out = vec![Output::default(); b - a];
            run(&mut f, &st(a, b, am, bm, ag, bg), &mut out);
            parts.extend(out);
        }
        assert_eq!(parts, whole);
    }

    #[test]
    fn tilt_error_is_the_exact_rotation() {
        let mut rng = ChaCha8Rng::seed_from_u64(6);
        for k in 0..2000 {
            // Half of them small, where the series branch is taken.
            let scale = if k % 2 == 0 { 1.5 } else { 0.03 };
            let phi = Vector3::new(rng.gen_range(-scale..scale), rng.gen_range(-scale..scale), 0.0);
            let up = Vector3::new(0.0, 0.0, -1.0);
            // u such that exp(φ) u = up.
            let u = dcm_from_quat(&quat_exp(&phi)).transpose() * up;
            let (a, b) = tilt_error(&u);
            assert!((a - phi[0]).abs() < 1e-12 * scale && (b - phi[1]).abs() < 1e-12 * scale, "{a} {b} vs {phi}");
            let (roll, pitch) = (rng.gen_range(-3.0..3.0), rng.gen_range(-1.5..1.5));
            let d = up_direction(roll, pitch);
            let (r2, p2) = tilt_from_accel(&(d * 9.8));
            assert!((wrap_pi(r2 - roll)).abs() < 1e-12 && (p2 - pitch).abs() < 1e-12);
        }
    }

    #[test]
    fn sigma_maps_the_error_covariance_to_euler_angles() {
        // Monte Carlo: sample φ ~ N(0, P), perturb, and compare the Euler spread.
        let mut rng = ChaCha8Rng::seed_from_u64(7);
        let e = Euler::new(0.4, -0.6, 2.0);
        let q = quat_from_euler(&e);
        let mut p = Matrix6::zeros();
        let a = Matrix3::new(0.01, 0.002, 0.0, 0.0, 0.008, 0.001, 0.003, 0.0, 0.02);
        p.fixed_view_mut::<3, 3>(0, 0).copy_from(&(a * a.transpose()));
        let chol = p.fixed_view::<3, 3>(0, 0).into_owned().cholesky().unwrap().l();
        let mut acc = [0.0; 3];
        let n = 20_000;
        for _ in 0..n {
            let phi = chol * Vector3::new(normal(&mut rng), normal(&mut rng), normal(&mut rng));
            let ep = euler_from_quat(&(quat_exp(&phi) * q));
            let d = [wrap_pi(ep.roll - e.roll), ep.pitch - e.pitch, wrap_pi(ep.yaw - e.yaw)];
            for k in 0..3 {
                acc[k] += d[k] * d[k];
            }
        }
        let sig = euler_sigma(&e, &dcm_from_quat(&q), &p);
        for k in 0..3 {
            let mc = (acc[k] / n as Real).sqrt();
            assert!((mc / sig[k] - 1.0).abs() < 0.03, "axis {k}: {mc} vs {}", sig[k]);
        }
    }

    #[test]
    fn mag_innovation_is_the_tilt_compensated_heading_error() {
        // The NED-angle form equals the calibrated tilt-compensated heading minus the yaw.
        let mut rng = ChaCha8Rng::seed_from_u64(8);
        let mut s = EsSettings::default();
        s.aiding.declination = 0.07;
        let mut f = Eskf::new(s).unwrap();
        for _ in 0..2000 {
            let e = Euler::new(rng.gen_range(-3.1..3.1), rng.gen_range(-1.55..1.55), rng.gen_range(-3.1..3.1));
            f.set_quat(quat_from_euler(&e));
            let m = Vector3::new(rng.gen_range(-50.0..50.0), rng.gen_range(-50.0..50.0), rng.gen_range(-50.0..50.0));
            let direct = f.mag_heading_innovation(&m, &(f.c_bn * m));
            let e = f.euler();
            let compensated = wrap_pi(f.aiding.heading(&m, e.roll, e.pitch) - e.yaw);
            assert!(wrap_pi(direct - compensated).abs() < 1e-9, "{direct} vs {compensated} at {e:?}");
        }
    }

    #[test]
    fn heading_update_is_the_joseph_form_of_its_restricted_gain() {
        let mut rng = ChaCha8Rng::seed_from_u64(9);
        let a = Matrix6::from_fn(|_, _| rng.gen_range(-1.0..1.0));
        let p0 = a * a.transpose() * 0.01 + Matrix6::identity() * 1e-4;
        let c_bn = dcm_from_quat(&quat_from_euler(&Euler::new(0.3, 0.9, -1.2)));
        let mut kc = KalmanCorrection { p: p0 };
        let (nu, r) = (0.05, 0.02);
        // A heading row with tilt terms, as at a dip of 66°.
        let hr = Vector3::new(-2.1, -0.4, 1.0);
        let dx = kc.heading(&EsSettings::default(), &c_bn, &hr, nu, r, 0.01);
        // The gain: P hᵀ / (h P hᵀ + r) with the tilt rows removed and the bias rows projected
        // on the body vertical.
        let h = Vector6::new(hr[0], hr[1], hr[2], 0.0, 0.0, 0.0);
        let mut k: Vector6<Real> = p0 * h / ((h.transpose() * p0 * h)[0] + r);
        k[0] = 0.0;
        k[1] = 0.0;
        let up = c_bn.row(2).transpose();
        let kb = up * up.dot(&Vector3::new(k[3], k[4], k[5]));
        k.fixed_rows_mut::<3>(BIAS).copy_from(&kb);
        let ikh = Matrix6::identity() - k * h.transpose();
        let expected = ikh * p0 * ikh.transpose() + k * k.transpose() * r;
        assert!((kc.p - expected).norm() < 1e-14 * expected.norm(), "{}", (kc.p - expected).norm());
        assert!((dx - k * nu).norm() < 1e-15);
        assert!(dx[0] == 0.0 && dx[1] == 0.0);
    }

    /// Worst residual `|ν(φ) − h · φ|` over random attitudes and error directions of size `eps`
    /// for the innovation `nu` of a measurement at the estimate `q` whose true attitude is
    /// `exp(φ) q`, with the row `row` at the estimate, for the heading-only model `h = e₃`
    /// and the full row.
    fn heading_residuals(rng: &mut ChaCha8Rng, eps: Real, attitude: &dyn Fn(&mut ChaCha8Rng) -> Euler, nu: &dyn Fn(&Quaternion<Real>, &Quaternion<Real>) -> Real, row: &dyn Fn(&Quaternion<Real>) -> Vector3<Real>) -> (Real, Real) {
        let (mut full, mut down) = (0.0 as Real, 0.0 as Real);
        for _ in 0..300 {
            let q = quat_from_euler(&attitude(rng));
            let dir = Vector3::new(normal(rng), normal(rng), normal(rng)).normalize();
            let phi = dir * eps;
            let truth = quat_exp(&phi) * q;
            let v = nu(&q, &truth);
            full = full.max((v - row(&q).dot(&phi)).abs());
            down = down.max((v - phi[2]).abs());
        }
        (full, down)
    }

    #[test]
    fn mag_heading_row_is_the_exact_linearisation_at_every_dip() {
        let mut rng = ChaCha8Rng::seed_from_u64(10);
        for dip_deg in [0.0 as Real, 30.0, 60.0, 66.0, 75.0, 80.0] {
            let dip = dip_deg.to_radians();
            let mut s = EsSettings::default();
            s.aiding.declination = rng.gen_range(-0.4..0.4);
            let dec = s.aiding.declination;
            let field = Vector3::new(dip.cos() * dec.cos(), dip.cos() * dec.sin(), dip.sin()) * 48.0;
            let f = std::cell::RefCell::new(Eskf::new(s).unwrap());
            // The magnetometer reads the reference field in the true body frame; the filter
            // judges it in its estimated frame.
            let nu = |q: &Quaternion<Real>, truth: &Quaternion<Real>| {
                let m = dcm_from_quat(truth).transpose() * field;
                let mut f = f.borrow_mut();
                f.set_quat(*q);
                f.mag_heading_innovation(&m, &(f.c_bn * m))
            };
            let row = |q: &Quaternion<Real>| {
                let m = dcm_from_quat(q).transpose() * field;
                heading_row(&(dcm_from_quat(q) * m))
            };
            let any = |r: &mut ChaCha8Rng| Euler::new(r.gen_range(-3.1..3.1), r.gen_range(-1.5..1.5), r.gen_range(-3.1..3.1));
            let tan2 = 1.0 + dip.tan().powi(2);
            for eps in [1e-2, 1e-3, 1e-4] {
                let (full, down) = heading_residuals(&mut rng, eps, &any, &nu, &row);
                // Second order: the residual over eps² stays bounded (and shrinks with eps).
                assert!(full < 2.0 * tan2 * eps * eps, "dip {dip_deg}°, |φ| {eps}: residual {full:e}");
                // The heading-only model leaves a first-order residual, tan I |φ| at worst.
                if dip_deg >= 30.0 {
                    assert!(down > 0.5 * dip.tan() * eps, "dip {dip_deg}°: e₃ residual {down:e}");
                }
            }
        }
    }

    #[test]
    fn course_heading_row_is_the_exact_linearisation() {
        let mut rng = ChaCha8Rng::seed_from_u64(11);
        for pitch_deg in [0.0 as Real, 20.0, 45.0, 60.0] {
            let p = pitch_deg.to_radians();
            let att = |r: &mut ChaCha8Rng| Euler::new(r.gen_range(-3.1..3.1), if r.gen() { p } else { -p }, r.gen_range(-3.1..3.1));
            // The course of a vehicle moving along its body x axis, as the filter's innovation.
            let nu = |q: &Quaternion<Real>, truth: &Quaternion<Real>| wrap_pi(heading_of(&dcm_from_quat(truth)) - heading_of(&dcm_from_quat(q)));
            let row = |q: &Quaternion<Real>| heading_row(&dcm_from_quat(q).column(0).into_owned());
            let sec2 = 1.0 + p.tan().powi(2);
            for eps in [1e-2, 1e-3, 1e-4] {
                let (full, down) = heading_residuals(&mut rng, eps, &att, &nu, &row);
                assert!(full < 2.0 * sec2 * eps * eps, "pitch {pitch_deg}°, |φ| {eps}: residual {full:e}");
                if pitch_deg >= 20.0 {
                    assert!(down > 0.5 * p.tan() * eps, "pitch {pitch_deg}°: e₃ residual {down:e}");
                }
            }
        }
    }

    #[test]
    fn second_order_low_pass_averages_motion_better_at_the_same_lag() {
        // A level, still sensor shaken north at 1 Hz (2 m/s², zero-mean velocity) after 20 s
        // at rest: the tilt error the shaking leaves, its onset included, is less than half with
        // two stages (0.42 of one stage's at 100 Hz).
        // A gyro glitch (0.05 rad about the pitch axis in 0.1 s) is corrected by the
        // accelerometer with about the same integrated error: the same lag. At 100 and 400 Hz
        // alike (time constants).
        let g = 9.80665;
        let run = |order: u32, hz: Real, shake: bool| {
            let dt = 1.0 / hz;
            let n = (60.0 * hz) as usize;
            let s = EsSettings { accel_lp_order: order, ..Default::default() }.with_disturbance(|d| d.rest_detection = false);
            let mut f = Eskf::new(s).unwrap();
            let (mut worst, mut integral) = (0.0 as Real, 0.0);
            for k in 0..n {
                let t = k as Real * dt;
                let a = if shake && t > 20.0 { 2.0 * (2.0 * crate::math::real::consts::PI * (t - 20.0)).cos() } else { 0.0 };
                let w = if !shake && (20.0..20.1).contains(&t) { 0.5 } else { 0.0 };
                f.update_imu(t, &Vector3::new(0.0, w, 0.0), &Vector3::new(a, 0.0, -g));
                let o = f.take_output();
                if t > 20.0 {
                    worst = worst.max(o.euler[1].abs());
                    integral += o.euler[1].abs() * dt;
                }
            }
            (worst, integral)
        };
        for hz in [100.0, 400.0] {
            let (one, two) = (run(1, hz, true).0, run(2, hz, true).0);
            assert!(two < 0.5 * one, "{hz} Hz: shaking leaves {two} rad with two stages, {one} with one");
            let (one, two) = (run(1, hz, false).1, run(2, hz, false).1);
            assert!((two / one - 1.0).abs() < 0.2, "{hz} Hz: integrated glitch error {two} against {one}");
        }
        assert!(Eskf::new(EsSettings { accel_lp_order: 3, ..Default::default() }).is_err());
    }

    #[test]
    fn invalid_settings_are_refused() {
        let mut s0 = EsSettings::default();
        s0.noise.tilt_noise = 0.0;
        assert!(Eskf::new(s0).is_err());
        assert!(Eskf::new(EsSettings::default().with_disturbance(|d| d.mag_norm_tol = -1.0)).is_err());
        assert!(Eskf::new(EsSettings::default().with_disturbance(|d| d.rest_time = Real::NAN)).is_err());
    }
}

