//! The paper's Extended Kalman Filter baseline (SYSTEM.md section 6) on Euler angles, with
//! optional gyroscope-bias states.
//!
//! State `x = (phi, theta, psi, b_x, b_y, b_z)`. The mean is propagated exactly through the
//! quaternion exponential (no forward-Euler error at high rates, no singularity at ±90°); the
//! covariance with the Jacobian of the Euler kinematics (4). Measurements are the levelled
//! roll/pitch, the calibrated magnetic heading and, for a car, the GPS course, each a direct
//! observation of one state (so `H` is a unit row and every update is a cheap scalar one),
//! with wrapped heading innovations and innovation gating. With `gyro_bias = false` the bias
//! block of the covariance stays zero, which is exactly the paper's 3-state filter.

use nalgebra::{Matrix3, Matrix3x6, Matrix6, Vector3, Vector6};

use crate::aiding::{Aiding, AidingSettings, VelocityDelta};
use crate::driver::{flags, Estimator, Output};
use crate::fmath::sqrt;
use crate::kinematics::{euler_rates_jacobian, propagate_euler, rate_matrix};
use crate::rotation::{dcm_from_euler, quat_from_euler, wrap_pi, Euler};

/// EKF tuning. Noise densities are continuous-time; standard deviations are per measurement.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct EkfSettings {
    pub aiding: AidingSettings,
    /// Estimate gyroscope biases (false: the paper's 3-state filter).
    pub gyro_bias: bool,
    /// Gyroscope white-noise density, rad/s/√Hz (angle random walk).
    pub gyro_noise: f64,
    /// Gyroscope bias random-walk density, rad/s/√s.
    pub bias_walk: f64,
    /// Standard deviation of the accelerometer roll/pitch measurement, rad.
    pub tilt_noise: f64,
    /// Standard deviation of the magnetic heading measurement, rad.
    pub heading_noise: f64,
    /// GPS velocity noise, m/s: the course's standard deviation is this over the ground speed,
    /// and the GPS acceleration's is `sqrt(2)` times this over the fix interval.
    pub course_noise: f64,
    /// Extra standard deviation of the GPS acceleration measurement, m/s^2 (vibration, model).
    pub accel_meas_noise: f64,
    /// Innovations beyond this many standard deviations are rejected (0 disables gating).
    pub gate_sigma: f64,
    /// After this many consecutive rejections of one measurement it is accepted again, so a
    /// filter that has drifted away cannot lock itself out for good.
    pub gate_recover: u32,
    /// Initial one-sigma uncertainties: tilt and heading (rad), bias (rad/s).
    pub init_tilt_sigma: f64,
    pub init_heading_sigma: f64,
    pub init_bias_sigma: f64,
}

impl Default for EkfSettings {
    fn default() -> Self {
        let deg = core::f64::consts::PI / 180.0;
        Self {
            aiding: AidingSettings::default(),
            gyro_bias: true,
            gyro_noise: 2.0 * deg / 60.0, // 2 °/√h
            bias_walk: 1e-5,
            tilt_noise: 2.0 * deg,
            heading_noise: 3.0 * deg,
            course_noise: 0.2,
            accel_meas_noise: 0.05,
            gate_sigma: 5.0,
            gate_recover: 200,
            init_tilt_sigma: 2.0 * deg,
            init_heading_sigma: 5.0 * deg,
            init_bias_sigma: 0.5 * deg,
        }
    }
}

impl EkfSettings {
    /// Checks every value, naming the first invalid one.
    pub fn validate(&self) -> Result<(), &'static str> {
        self.aiding.validate()?;
        let positive = [
            (self.gyro_noise, "gyro_noise must be positive (rad/s/√Hz)"),
            (self.tilt_noise, "tilt_noise must be positive (rad)"),
            (self.heading_noise, "heading_noise must be positive (rad)"),
            (self.course_noise, "course_noise must be positive (m/s)"),
            (self.accel_meas_noise, "accel_meas_noise must be positive (m/s^2)"),
            (self.init_tilt_sigma, "init_tilt_sigma must be positive (rad)"),
            (self.init_heading_sigma, "init_heading_sigma must be positive (rad)"),
        ];
        for (v, msg) in positive {
            if !(v.is_finite() && v > 0.0) {
                return Err(msg);
            }
        }
        let non_negative = [
            (self.bias_walk, "bias_walk must be non-negative (rad/s/√s)"),
            (self.gate_sigma, "gate_sigma must be non-negative"),
            (self.init_bias_sigma, "init_bias_sigma must be non-negative (rad/s)"),
        ];
        for (v, msg) in non_negative {
            if !(v.is_finite() && v >= 0.0) {
                return Err(msg);
            }
        }
        Ok(())
    }
}

/// Consecutive-rejection counter of one gated measurement channel.
#[derive(Clone, Copy, Debug, Default)]
struct Gate {
    rejected: u32,
}

impl Gate {
    /// Whether an innovation `nu` with variance `s` passes; counts rejections.
    fn pass(&mut self, nu: f64, s: f64, sigma: f64, recover: u32) -> bool {
        if sigma <= 0.0 || nu * nu <= sigma * sigma * s || self.rejected >= recover {
            self.rejected = 0;
            true
        } else {
            self.rejected += 1;
            false
        }
    }
}

#[derive(Clone, Debug)]
pub struct Ekf {
    s: EkfSettings,
    aiding: Aiding,
    x: Vector6<f64>,
    p: Matrix6<f64>,
    t: f64,
    initialised: bool,
    heading_set: bool,
    pending_mag: Option<Vector3<f64>>,
    omega: Vector3<f64>,
    gates: [Gate; 4],
    flags: u32,
}

/// Initial tilt uncertainty (rad) when the first samples show motion.
const MOVING_START_TILT_SIGMA: f64 = 0.5;

const TILT: usize = 0;
const HEADING: usize = 1;
const COURSE: usize = 2;
const GPS_ACCEL: usize = 3;

impl Ekf {
    pub fn new(settings: EkfSettings) -> Result<Self, &'static str> {
        settings.validate()?;
        Ok(Self {
            s: settings,
            aiding: Aiding::new(settings.aiding),
            x: Vector6::zeros(),
            p: Matrix6::zeros(),
            t: 0.0,
            initialised: false,
            heading_set: false,
            pending_mag: None,
            omega: Vector3::zeros(),
            gates: [Gate::default(); 4],
            flags: 0,
        })
    }

    pub fn settings(&self) -> &EkfSettings {
        &self.s
    }

    pub fn euler(&self) -> Euler {
        Euler::new(self.x[0], self.x[1], self.x[2])
    }

    pub fn covariance(&self) -> &Matrix6<f64> {
        &self.p
    }

    fn initialise(&mut self, t: f64, gyro: &Vector3<f64>, accel: &Vector3<f64>) {
        let (roll, pitch) = crate::measurement::tilt_from_accel(accel);
        let (mut ti, hi, bi) = (self.s.init_tilt_sigma, self.s.init_heading_sigma, self.s.init_bias_sigma);
        // Started while moving: the levelled attitude may be off by the acceleration's tilt,
        // so it must not be trusted enough to gate out the measurements that correct it.
        if (accel.norm() - self.s.aiding.gravity).abs() > 0.5 || gyro.norm() > 0.1 {
            ti = ti.max(MOVING_START_TILT_SIGMA);
        }
        self.x = Vector6::new(roll, pitch, 0.0, 0.0, 0.0, 0.0);
        let bias_var = if self.s.gyro_bias { bi * bi } else { 0.0 };
        self.p = Matrix6::from_diagonal(&Vector6::new(ti * ti, ti * ti, hi * hi, bias_var, bias_var, bias_var));
        self.t = t;
        self.initialised = true;
        if let Some(m) = self.pending_mag.take() {
            self.set_heading(self.aiding.heading(&m, roll, pitch));
        }
    }

    /// Sets the heading outright (first magnetometer or course sample), resetting its
    /// correlations: an initial guess of zero carries no information to keep.
    fn set_heading(&mut self, yaw: f64) {
        self.x[2] = wrap_pi(yaw);
        for j in 0..6 {
            self.p[(2, j)] = 0.0;
            self.p[(j, 2)] = 0.0;
        }
        self.p[(2, 2)] = self.s.init_heading_sigma * self.s.init_heading_sigma;
        self.heading_set = true;
    }

    fn predict(&mut self, omega_raw: &Vector3<f64>, dt: f64) {
        let bias = Vector3::new(self.x[3], self.x[4], self.x[5]);
        let w = omega_raw - bias;
        let e = self.euler();
        let (em, saturated) = rate_matrix(&e);
        if saturated {
            self.flags |= flags::PITCH_SATURATED;
        }
        let phi = Matrix3::identity() + euler_rates_jacobian(&e, &w) * dt;
        let gam = -em * dt;
        let paa = self.p.fixed_view::<3, 3>(0, 0).into_owned();
        let pab = self.p.fixed_view::<3, 3>(0, 3).into_owned();
        let pbb = self.p.fixed_view::<3, 3>(3, 3).into_owned();
        // F P F^T with F = [[Φ, Γ], [0, I]], done blockwise (half the work of 6×6 products).
        let top = phi * pab + gam * pbb;
        let q_angles = em * em.transpose() * (self.s.gyro_noise * self.s.gyro_noise * dt);
        let new_paa = (phi * paa + gam * pab.transpose()) * phi.transpose() + top * gam.transpose() + q_angles;
        let new_paa = (new_paa + new_paa.transpose()) * 0.5;
        self.p.fixed_view_mut::<3, 3>(0, 0).copy_from(&new_paa);
        self.p.fixed_view_mut::<3, 3>(0, 3).copy_from(&top);
        self.p.fixed_view_mut::<3, 3>(3, 0).copy_from(&top.transpose());
        if self.s.gyro_bias {
            let qb = self.s.bias_walk * self.s.bias_walk * dt;
            for i in 3..6 {
                self.p[(i, i)] += qb;
            }
        }
        let e2 = propagate_euler(&e, &w, dt);
        self.x[0] = e2.roll;
        self.x[1] = e2.pitch;
        self.x[2] = e2.yaw;
    }

    /// Scalar update of state `i` with innovation `nu` (already wrapped where angular) and
    /// measurement variance `r`. Returns false when gated out.
    fn update_state(&mut self, i: usize, nu: f64, r: f64, gate: usize) -> bool {
        let s = self.p[(i, i)] + r;
        if !self.gates[gate].pass(nu, s, self.s.gate_sigma, self.s.gate_recover) {
            return false;
        }
        let k: Vector6<f64> = self.p.column(i) / s;
        self.x += k * nu;
        // P − K S K^T, symmetric by construction.
        self.p -= k * k.transpose() * s;
        self.x[0] = wrap_pi(self.x[0]);
        self.x[2] = wrap_pi(self.x[2]);
        true
    }

    fn c_nb(&self) -> Matrix3<f64> {
        dcm_from_euler(&self.euler()).transpose()
    }

    /// The GPS acceleration update: `nu = φ × f̄_n = −[f̄_n×] M δe`, where `M` maps Euler-angle
    /// corrections to the NED rotation vector (columns: the roll axis `Rz Ry e1`, the pitch
    /// axis `Rz e2`, and `e3`).
    fn update_velocity_delta(&mut self, d: &VelocityDelta) -> bool {
        let e = self.euler();
        let (st, ct) = (crate::fmath::sin(e.pitch), crate::fmath::cos(e.pitch));
        let (sp, cp) = (crate::fmath::sin(e.yaw), crate::fmath::cos(e.yaw));
        let m = Matrix3::new(ct * cp, -sp, 0.0, ct * sp, cp, 0.0, -st, 0.0, 1.0);
        let ha = -crate::rotation::skew(&d.f_mean_n) * m;
        let mut h = Matrix3x6::zeros();
        h.fixed_view_mut::<3, 3>(0, 0).copy_from(&ha);
        let sv = self.s.course_noise / d.dt;
        let r = 2.0 * sv * sv + self.s.accel_meas_noise * self.s.accel_meas_noise;
        let pht = self.p * h.transpose();
        let s = h * pht + Matrix3::identity() * r;
        let Some(s_inv) = s.try_inverse() else { return false };
        let m2 = (d.nu.transpose() * s_inv * d.nu)[0];
        if !self.gates[GPS_ACCEL].pass(sqrt(m2), 1.0, self.s.gate_sigma, self.s.gate_recover) {
            return false;
        }
        let k = pht * s_inv;
        self.x += k * d.nu;
        // Joseph-free form kept symmetric: P − K S K^T.
        self.p -= k * s * k.transpose();
        self.p = (self.p + self.p.transpose()) * 0.5;
        self.x[0] = wrap_pi(self.x[0]);
        self.x[2] = wrap_pi(self.x[2]);
        true
    }
}

impl Estimator for Ekf {
    fn update_imu(&mut self, t: f64, gyro: &Vector3<f64>, accel: &Vector3<f64>) {
        if !self.initialised {
            self.initialise(t, gyro, accel);
            self.omega = *gyro;
            return;
        }
        let dt = t - self.t;
        if dt > 0.0 {
            self.predict(gyro, dt);
        }
        self.t = t;
        self.omega = *gyro;
        let w = gyro - Vector3::new(self.x[3], self.x[4], self.x[5]);
        match self.aiding.tilt(t, &w, accel, self.x[0], self.x[1]) {
            Some(tilt) => {
                if tilt.compensated {
                    self.flags |= flags::ACCEL_COMPENSATED;
                }
                let r = self.s.tilt_noise * self.s.tilt_noise * tilt.variance_scale;
                // Roll and pitch are gated together: a disturbance shows in both.
                let nu_r = wrap_pi(tilt.roll - self.x[0]);
                let nu_p = tilt.pitch - self.x[1];
                let s_r = self.p[(0, 0)] + r;
                let s_p = self.p[(1, 1)] + r;
                let m2 = nu_r * nu_r / s_r + nu_p * nu_p / s_p;
                if self.gates[TILT].pass(sqrt(m2), 1.0, self.s.gate_sigma, self.s.gate_recover) {
                    self.update_state(0, nu_r, r, TILT);
                    let nu_p = tilt.pitch - self.x[1];
                    self.update_state(1, nu_p, r, TILT);
                    self.flags |= flags::ACCEL_USED;
                } else {
                    self.flags |= flags::ACCEL_GATED;
                }
            }
            None => self.flags |= flags::ACCEL_REJECTED,
        }
        if self.s.aiding.gps_accel_update {
            self.aiding.accumulate(accel, &dcm_from_euler(&self.euler()));
        }
    }

    fn update_mag(&mut self, _t: f64, mag: &Vector3<f64>) {
        if !self.s.aiding.use_mag {
            return;
        }
        if !self.initialised {
            self.pending_mag = Some(*mag);
            return;
        }
        let yaw = self.aiding.heading(mag, self.x[0], self.x[1]);
        if !self.heading_set {
            self.set_heading(yaw);
            return;
        }
        let r = self.s.heading_noise * self.s.heading_noise;
        if self.update_state(2, wrap_pi(yaw - self.x[2]), r, HEADING) {
            self.flags |= flags::MAG_USED;
        } else {
            self.flags |= flags::MAG_GATED;
        }
    }

    fn update_gps(&mut self, t: f64, _lla: &Vector3<f64>, vel_ned: &Vector3<f64>) {
        let gm = self.aiding.on_gps(t, vel_ned, &self.c_nb());
        if !self.initialised {
            return;
        }
        if !self.heading_set && !self.s.aiding.use_mag {
            if let Some(c) = self.aiding.latest_course(t).filter(|_| self.s.aiding.gps_course_is_heading) {
                self.set_heading(c);
            }
            return;
        }
        if let Some(d) = gm.velocity_delta {
            if self.update_velocity_delta(&d) {
                self.flags |= flags::GPS_ACCEL_USED;
            } else {
                self.flags |= flags::GPS_ACCEL_GATED;
            }
        }
        if let Some(c) = gm.course {
            let sd = self.s.course_noise / c.speed;
            if self.update_state(2, wrap_pi(c.yaw - self.x[2]), sd * sd, COURSE) {
                self.flags |= flags::COURSE_USED;
            } else {
                self.flags |= flags::COURSE_GATED;
            }
        }
    }

    fn take_output(&mut self) -> Output {
        let e = self.euler();
        let q = quat_from_euler(&e);
        let mut f = core::mem::take(&mut self.flags);
        if !self.initialised {
            f |= flags::NOT_INITIALISED;
        }
        if !self.heading_set {
            f |= flags::HEADING_UNINITIALISED;
        }
        Output {
            quat: [q.w, q.i, q.j, q.k],
            euler: [e.roll, e.pitch, e.yaw],
            gyro_bias: [self.x[3], self.x[4], self.x[5]],
            sigma: [sqrt(self.p[(0, 0)]), sqrt(self.p[(1, 1)]), sqrt(self.p[(2, 2)])],
            flags: f,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::driver::{run, Streams};
    use crate::kinematics::propagate_quat;
    use crate::rotation::{dcm_from_quat, euler_from_quat};
    use nalgebra::Quaternion;
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;
    use rand_distr_free::normal;

    /// Box-Muller normal samples, to avoid another dependency for tests.
    mod rand_distr_free {
        use rand::Rng;
        pub fn normal<R: Rng>(rng: &mut R) -> f64 {
            let u1: f64 = rng.gen_range(f64::EPSILON..1.0);
            let u2: f64 = rng.gen();
            (-2.0 * u1.ln()).sqrt() * (2.0 * core::f64::consts::PI * u2).cos()
        }
    }

    /// A wobbling, turning sensor with a gyro bias; returns streams and the truth.
    fn synthetic(n: usize, dt: f64, bias: Vector3<f64>, seed: u64) -> (Vec<f64>, Vec<[f64; 6]>, Vec<[f64; 3]>, Vec<Quaternion<f64>>) {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let g = Vector3::new(0.0, 0.0, 9.80665);
        let m_n = Vector3::new(26.4, 2.7, 39.9);
        let mut q = Quaternion::new(1.0, 0.0, 0.0, 0.0);
        let (mut t, mut imu, mut mag, mut truth) = (vec![], vec![], vec![], vec![]);
        for k in 0..n {
            let tk = k as f64 * dt;
            let w = Vector3::new(0.3 * (0.7 * tk).sin(), 0.2 * (0.5 * tk).cos(), 0.25 * (0.13 * tk).sin() + 0.1);
            if k > 0 {
                q = propagate_quat(&q, &w, dt);
            }
            let cnb = dcm_from_quat(&q).transpose();
            let f = -(cnb * g);
            let m = cnb * m_n;
            let noise = |rng: &mut ChaCha8Rng, s: f64| Vector3::new(normal(rng) * s, normal(rng) * s, normal(rng) * s);
            let wg = w + bias + noise(&mut rng, 0.003);
            let fa = f + noise(&mut rng, 0.02);
            let mm = m + noise(&mut rng, 0.1);
            t.push(tk);
            imu.push([wg[0], wg[1], wg[2], fa[0], fa[1], fa[2]]);
            mag.push([mm[0], mm[1], mm[2]]);
            truth.push(q);
        }
        (t, imu, mag, truth)
    }

    /// Settings whose declination turns the synthetic field's magnetic heading into true heading.
    fn settings() -> EkfSettings {
        let mut s = EkfSettings::default();
        s.aiding.declination = 2.7f64.atan2(26.4);
        s
    }

    fn rms_angle(out: &[Output], truth: &[Quaternion<f64>], from: usize) -> f64 {
        let mut s = 0.0;
        for (o, q) in out[from..].iter().zip(&truth[from..]) {
            let qe = Quaternion::new(o.quat[0], o.quat[1], o.quat[2], o.quat[3]);
            let a = crate::rotation::quat_angle_between(&qe, q);
            s += a * a;
        }
        (s / (out.len() - from) as f64).sqrt()
    }

    #[test]
    fn tracks_attitude_and_learns_bias() {
        let bias = Vector3::new(0.01, -0.008, 0.005);
        let (t, imu, mag, truth) = synthetic(30_000, 0.01, bias, 1);
        let mut ekf = Ekf::new(settings()).unwrap();
        let mut out = vec![Output::default(); t.len()];
        let s = Streams { t_imu: &t, imu: &imu, t_mag: &t, mag: &mag, t_gps: &[], gps: &[] };
        run(&mut ekf, &s, &mut out);
        let err = rms_angle(&out, &truth, 10_000);
        assert!(err < 0.5f64.to_radians(), "rms {} deg", err.to_degrees());
        let b = out.last().unwrap().gyro_bias;
        assert!((Vector3::from(b) - bias).norm() < 0.002, "bias {b:?}");
        assert!(out.iter().all(|o| o.quat.iter().all(|v| v.is_finite())));
        // Without bias states the filter cannot remove the drift as well.
        let mut ekf3 = Ekf::new(EkfSettings { gyro_bias: false, ..settings() }).unwrap();
        let mut out3 = vec![Output::default(); t.len()];
        run(&mut ekf3, &s, &mut out3);
        assert!(out3.iter().all(|o| o.gyro_bias == [0.0; 3]));
        assert!(rms_angle(&out3, &truth, 10_000) > err);
    }

    #[test]
    fn chunked_run_equals_single_run() {
        let (t, imu, mag, _) = synthetic(5_000, 0.01, Vector3::new(0.01, 0.0, 0.0), 2);
        // Magnetometer at a third of the rate, offset in time.
        let t_mag: Vec<f64> = t.iter().step_by(3).map(|x| x + 0.004).collect();
        let mag3: Vec<[f64; 3]> = mag.iter().step_by(3).copied().collect();
        let gps_t: Vec<f64> = (0..50).map(|k| k as f64).collect();
        let gps: Vec<[f64; 6]> = gps_t.iter().map(|_| [38.0, 46.0, 1350.0, 5.0, 1.0, 0.0]).collect();
        let mut whole = vec![Output::default(); t.len()];
        let mut ekf = Ekf::new(settings()).unwrap();
        run(&mut ekf, &Streams { t_imu: &t, imu: &imu, t_mag: &t_mag, mag: &mag3, t_gps: &gps_t, gps: &gps }, &mut whole);
        let mut ekf = Ekf::new(settings()).unwrap();
        let mut parts = Vec::new();
        let cuts = [0.0, 3.3, 17.0, 17.001, 33.0, 1e9];
        for w in cuts.windows(2) {
            let sel = |ts: &[f64]| -> (usize, usize) {
                (ts.partition_point(|&x| x < w[0]), ts.partition_point(|&x| x < w[1]))
            };
            let (a, b) = sel(&t);
            let (am, bm) = sel(&t_mag);
            let (ag, bg) = sel(&gps_t);
            let mut out = vec![Output::default(); b - a];
            run(&mut ekf, &Streams { t_imu: &t[a..b], imu: &imu[a..b], t_mag: &t_mag[am..bm], mag: &mag3[am..bm], t_gps: &gps_t[ag..bg], gps: &gps[ag..bg] }, &mut out);
            parts.extend(out);
        }
        assert_eq!(parts, whole);
    }

    #[test]
    fn wrapped_heading_innovation_has_no_spikes() {
        // Spinning in yaw through ±180° many times: the estimate must follow without 360° jumps.
        let n = 20_000;
        let dt = 0.01;
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let m_n = Vector3::new(26.4, 2.7, 39.9);
        let g = Vector3::new(0.0, 0.0, 9.80665);
        let (mut t, mut imu, mut mag, mut truth) = (vec![], vec![], vec![], vec![]);
        let mut q = Quaternion::new(1.0, 0.0, 0.0, 0.0);
        let w = Vector3::new(0.0, 0.0, 0.6);
        for k in 0..n {
            if k > 0 {
                q = propagate_quat(&q, &w, dt);
            }
            let cnb = dcm_from_quat(&q).transpose();
            let f = -(cnb * g);
            let m = cnb * m_n;
            t.push(k as f64 * dt);
            imu.push([w[0], w[1], w[2] + 0.002 * normal(&mut rng), f[0], f[1], f[2]]);
            mag.push([m[0] + 0.2 * normal(&mut rng), m[1], m[2]]);
            truth.push(q);
        }
        let mut ekf = Ekf::new(settings()).unwrap();
        let mut out = vec![Output::default(); n];
        run(&mut ekf, &Streams { t_imu: &t, imu: &imu, t_mag: &t, mag: &mag, t_gps: &[], gps: &[] }, &mut out);
        let worst = out.iter().zip(&truth).skip(100).map(|(o, q)| wrap_pi(o.euler[2] - euler_from_quat(q).yaw).abs()).fold(0.0, f64::max);
        assert!(worst < 2f64.to_radians(), "worst yaw error {} deg", worst.to_degrees());
    }

    #[test]
    fn invalid_settings_are_refused() {
        assert!(Ekf::new(EkfSettings { tilt_noise: -1.0, ..Default::default() }).is_err());
        assert!(Ekf::new(EkfSettings { gyro_noise: f64::NAN, ..Default::default() }).is_err());
        let mut a = EkfSettings::default();
        a.aiding.gravity = 0.0;
        assert!(Ekf::new(a).is_err());
    }
}
