//! The Euler EKF's online field-norm / dip gate (`FilterSettings::mag_gate`, the shared
//! `MagMonitor`): a switched body-frame field (an electrical load) must not pull the heading
//! when the gate is on, and the gate must stay silent (and the filter unchanged) when it is off.

use nalgebra::{Quaternion, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use mpo_ahrs_core::aiding::disturbance::DisturbanceSettings;
use mpo_ahrs_core::driver::{run, Output, Streams};
use mpo_ahrs_core::filter::euler::ekf::{Ekf, EkfSettings};
use mpo_ahrs_core::flags;
use mpo_ahrs_core::math::kinematics::propagate_quat;
use mpo_ahrs_core::math::rotation::{dcm_from_quat, euler_from_quat, wrap_pi};

const DT: f64 = 0.01;
const LOAD_ON: (f64, f64) = (150.0, 210.0);

/// Times (s), IMU rows, magnetometer rows (uT) and the true attitude of a synthetic run.
type Run = (Vec<f64>, Vec<[f64; 6]>, Vec<[f64; 3]>, Vec<Quaternion<f64>>);

fn normal(rng: &mut ChaCha8Rng) -> f64 {
    let u1: f64 = rng.gen_range(f64::EPSILON..1.0);
    let u2: f64 = rng.gen();
    (-2.0 * u1.ln()).sqrt() * (2.0 * core::f64::consts::PI * u2).cos()
}

/// A gently rocking sensor turning at 3 deg/s; from `LOAD_ON.0` to `LOAD_ON.1` s an 8 uT
/// body-frame field (along body y: a heading error of ~17 deg) is added to the magnetometer.
fn streams() -> Run {
    let mut rng = ChaCha8Rng::seed_from_u64(11);
    let g = Vector3::new(0.0, 0.0, 9.80665);
    let m_n = Vector3::new(26.4, 2.7, 39.9);
    let load = Vector3::new(0.0, 8.0, 0.0);
    let mut q = Quaternion::new(1.0, 0.0, 0.0, 0.0);
    let (mut t, mut imu, mut mag, mut truth) = (vec![], vec![], vec![], vec![]);
    for k in 0..26_000 {
        let tk = k as f64 * DT;
        let w = Vector3::new(0.05 * (0.7 * tk).sin(), 0.04 * (0.5 * tk).cos(), 3f64.to_radians());
        if k > 0 {
            q = propagate_quat(&q, &w, DT);
        }
        let cnb = dcm_from_quat(&q).transpose();
        let f = -(cnb * g);
        let on = tk >= LOAD_ON.0 && tk < LOAD_ON.1;
        let m = cnb * m_n + if on { load } else { Vector3::zeros() };
        t.push(tk);
        imu.push([w[0] + 0.001 * normal(&mut rng), w[1] + 0.001 * normal(&mut rng), w[2] + 0.001 * normal(&mut rng),
                  f[0] + 0.02 * normal(&mut rng), f[1] + 0.02 * normal(&mut rng), f[2] + 0.02 * normal(&mut rng)]);
        mag.push([m[0] + 0.125 * normal(&mut rng), m[1] + 0.125 * normal(&mut rng), m[2] + 0.125 * normal(&mut rng)]);
        truth.push(q);
    }
    (t, imu, mag, truth)
}

fn run_ekf(gate: bool) -> (Vec<f64>, Vec<Output>, Vec<Quaternion<f64>>) {
    let (t, imu, mag, truth) = streams();
    let mut s = EkfSettings::default();
    s.aiding.declination = 2.7f64.atan2(26.4);
    // Heading noise for a clean field, 0.05 rad per sample (the default 0.05 rad·√s, 0.5 rad per
    // sample at 100 Hz, is for slow calibration residuals).
    s.noise.heading_noise = 0.05 * DT.sqrt();
    if gate {
        s.mag_gate = DisturbanceSettings {
            mag_rejection: true,
            mag_norm_tol: 0.01,
            mag_dip_tol: 0.01,
            mag_undisturbed_time: 5.0,
            mag_lp_tau: 0.5,
            ..Default::default()
        };
    }
    let mut ekf = Ekf::new(s).unwrap();
    let mut out = vec![Output::default(); t.len()];
    run(&mut ekf, &Streams { t_imu: &t, imu: &imu, t_mag: &t, mag: &mag, t_gps: &[], gps: &[] }, &mut out);
    (t, out, truth)
}

fn worst_yaw_error_deg(t: &[f64], out: &[Output], truth: &[Quaternion<f64>], from: f64, to: f64) -> f64 {
    t.iter()
        .zip(out.iter().zip(truth))
        .filter(|(tk, _)| **tk >= from && **tk < to)
        .map(|(_, (o, q))| wrap_pi(o.euler[2] - euler_from_quat(q).yaw).abs().to_degrees())
        .fold(0.0, f64::max)
}

#[test]
fn gate_rejects_a_switched_load_and_is_silent_when_off() {
    let (t, gated, truth) = run_ekf(true);
    let (_, open, _) = run_ekf(false);
    let flagged = |out: &[Output], from: f64, to: f64| {
        let sel: Vec<_> = t.iter().zip(out).filter(|(tk, _)| **tk >= from && **tk < to).collect();
        sel.iter().filter(|(_, o)| o.flags & flags::MAG_DISTURBED != 0).count() as f64 / sel.len() as f64
    };
    // The 8 uT load changes norm and dip by ~1-2 %: flagged nearly throughout, and for the
    // undisturbed time after it; the undisturbed field before it is not.
    assert!(flagged(&gated, LOAD_ON.0, LOAD_ON.1) > 0.9, "flagged {}", flagged(&gated, LOAD_ON.0, LOAD_ON.1));
    assert!(flagged(&gated, LOAD_ON.1, LOAD_ON.1 + 4.9) > 0.99);
    assert!(flagged(&gated, 20.0, LOAD_ON.0) < 0.01, "false alarms {}", flagged(&gated, 20.0, LOAD_ON.0));
    assert!(open.iter().all(|o| o.flags & flags::MAG_DISTURBED == 0));
    // Without the gate the load pulls the heading by degrees; with it the gyro holds it.
    let e_open = worst_yaw_error_deg(&t, &open, &truth, LOAD_ON.0, LOAD_ON.1 + 10.0);
    let e_gated = worst_yaw_error_deg(&t, &gated, &truth, LOAD_ON.0, LOAD_ON.1 + 10.0);
    assert!(e_open > 5.0, "ungated worst yaw error {e_open} deg");
    assert!(e_gated < 1.0, "gated worst yaw error {e_gated} deg");
    // Before the load both filters see the same accepted samples.
    let before = worst_yaw_error_deg(&t, &gated, &truth, 60.0, LOAD_ON.0);
    assert!(before < 1.0, "gated yaw error before the load {before} deg");
}

#[test]
fn invalid_gate_settings_are_refused() {
    let mut s = EkfSettings::default();
    s.mag_gate.mag_norm_tol = -0.1;
    assert!(Ekf::new(s).is_err());
}
