//! The calls that steer a running filter, for all four: `reset` gives a new filter's output,
//! `set_state(state())` continues bit for bit, `set_yaw` sets the heading and keeps the tilt and
//! the gyro bias.

use nalgebra::Vector3;

use mpo_ahrs_core::driver::{run_with, Estimator, Output, Streams};
use mpo_ahrs_core::filter::error_state::eskf::Eskf;
use mpo_ahrs_core::filter::error_state::esmpo::{Esmpo, EsmpoSettings};
use mpo_ahrs_core::filter::error_state::EsSettings;
use mpo_ahrs_core::filter::euler::ekf::{Ekf, EkfSettings};
use mpo_ahrs_core::filter::euler::mpo::{Mpo, MpoSettings};
use mpo_ahrs_core::flags;
use mpo_ahrs_core::math::rotation::{dcm_from_quat, quat_from_euler, wrap_pi, Euler};

const DT: f64 = 0.01;
const G: f64 = 9.80665;

/// IMU rows, magnetometer and GPS rows of a car circling at 10 m/s (a turn every 63 s) with a
/// gyro bias, on timestamps `t`, `t_mag` (50 Hz) and `t_gps` (1 Hz).
struct Drive {
    t: Vec<f64>,
    imu: Vec<[f64; 6]>,
    t_mag: Vec<f64>,
    mag: Vec<[f64; 3]>,
    t_gps: Vec<f64>,
    gps: Vec<[f64; 6]>,
}

fn drive(seconds: f64) -> Drive {
    let (v, w) = (10.0, 0.1);
    let bias = Vector3::new(0.004, -0.003, 0.002);
    let field = Vector3::new(20.0, 1.0, 45.0);
    let mut d = Drive { t: vec![], imu: vec![], t_mag: vec![], mag: vec![], t_gps: vec![], gps: vec![] };
    let n = (seconds / DT) as usize;
    for k in 0..n {
        let t = k as f64 * DT;
        let yaw = 0.3 + w * t;
        // A small periodic roll and pitch, so that the tilt is not trivially level.
        let (roll, pitch) = (0.02 * (0.5 * t).sin(), 0.01 * (0.3 * t).cos());
        let c_bn = dcm_from_quat(&quat_from_euler(&Euler::new(roll, pitch, yaw)));
        let a_n = Vector3::new(-yaw.sin(), yaw.cos(), 0.0) * (v * w);
        let f_b = c_bn.transpose() * (a_n - Vector3::new(0.0, 0.0, G));
        // The body rate of the turn (roll and pitch rates are small and left out: the filters see
        // a slightly inconsistent but smooth input, which is all these tests need).
        let w_b = c_bn.transpose() * Vector3::new(0.0, 0.0, w) + bias;
        d.t.push(t);
        d.imu.push([w_b[0], w_b[1], w_b[2], f_b[0], f_b[1], f_b[2]]);
        if k % 2 == 1 {
            let m = c_bn.transpose() * field;
            d.t_mag.push(t + 0.003);
            d.mag.push([m[0], m[1], m[2]]);
        }
        if k % 100 == 50 {
            let r = v / w;
            let (north, east) = (r * (yaw.sin() - 0.3f64.sin()), -r * (yaw.cos() - 0.3f64.cos()));
            d.t_gps.push(t);
            d.gps.push([45.0 + north / 6.371e6 * 57.29577951308232, 7.0 + east / 4.505e6 * 57.29577951308232, 300.0,
                        v * yaw.cos(), v * yaw.sin(), 0.0]);
        }
    }
    d
}

/// The samples of `d` with `from <= t < to`, run through `est`.
fn run_span<E: Estimator>(est: &mut E, d: &Drive, from: f64, to: f64) -> Vec<Output> {
    let span = |ts: &[f64]| (ts.partition_point(|&x| x < from), ts.partition_point(|&x| x < to));
    let ((a, b), (am, bm), (ag, bg)) = (span(&d.t), span(&d.t_mag), span(&d.t_gps));
    let s = Streams { t_imu: &d.t[a..b], imu: &d.imu[a..b], t_mag: &d.t_mag[am..bm], mag: &d.mag[am..bm], t_gps: &d.t_gps[ag..bg], gps: &d.gps[ag..bg] };
    let mut out = Vec::with_capacity(b - a);
    run_with(est, &s, |o| out.push(o));
    out
}

/// Every number of every row, as bits: equal means bit-identical.
fn bits(out: &[Output]) -> Vec<u64> {
    out.iter()
        .flat_map(|o| o.quat.iter().chain(&o.euler).chain(&o.gyro_bias).chain(&o.sigma).map(|v| v.to_bits()).chain([o.flags as u64]))
        .collect()
}

macro_rules! lifecycle_tests {
    ($name:ident, $new:expr, $other:expr) => {
        mod $name {
            use super::*;

            #[test]
            fn state_round_trip_is_bit_identical() {
                let d = drive(120.0);
                let mut a = $new;
                run_span(&mut a, &d, 0.0, 40.0);
                let st = a.state();
                let ahead = run_span(&mut a, &d, 40.0, 120.0);
                // A new filter given the state continues exactly as the one it came from...
                let mut b = $new;
                b.set_state(&st).unwrap();
                assert_eq!(bits(&run_span(&mut b, &d, 40.0, 120.0)), bits(&ahead));
                // ...and so does the filter itself, wound back to it.
                a.set_state(&st).unwrap();
                assert_eq!(bits(&run_span(&mut a, &d, 40.0, 120.0)), bits(&ahead));
                // The state is not nothing: a new filter without it gives other output.
                assert_ne!(bits(&run_span(&mut $new, &d, 40.0, 120.0)), bits(&ahead));
                // A filter of other settings refuses it, unchanged.
                let mut c = $other;
                let before = c.state();
                assert!(c.set_state(&st).is_err());
                assert_eq!(bits(&run_span(&mut c, &d, 0.0, 10.0)), bits(&run_span(&mut { let mut x = $other; x.set_state(&before).unwrap(); x }, &d, 0.0, 10.0)));
            }

            #[test]
            fn reset_gives_a_new_filters_output() {
                let d = drive(60.0);
                let fresh = run_span(&mut $new, &d, 0.0, 60.0);
                let mut a = $new;
                run_span(&mut a, &d, 0.0, 30.0);
                a.reset();
                assert!(!a.started());
                assert_eq!(bits(&run_span(&mut a, &d, 0.0, 60.0)), bits(&fresh));
            }

            #[test]
            fn set_yaw_keeps_tilt_and_bias() {
                let d = drive(30.0);
                let mut a = $new;
                assert!(a.set_yaw(1.0).is_err(), "no attitude before the start");
                run_span(&mut a, &d, 0.0, 20.0);
                assert!(a.started());
                let before = a.take_output();
                for yaw in [2.5, -3.0, 0.0] {
                    a.set_yaw(yaw).unwrap();
                    let o = a.take_output();
                    assert!(wrap_pi(o.euler[2] - yaw).abs() < 1e-12, "yaw {} for {yaw}", o.euler[2]);
                    assert!((o.euler[0] - before.euler[0]).abs() < 1e-12 && (o.euler[1] - before.euler[1]).abs() < 1e-12, "tilt {:?} before {:?}", o.euler, before.euler);
                    assert_eq!(o.gyro_bias, before.gyro_bias);
                    assert!(o.flags & flags::HEADING_UNINITIALISED == 0);
                }
                assert!(a.set_yaw(f64::NAN).is_err());
                // The filter runs on from the heading set, and the course (the car's heading)
                // brings it back to the truth.
                let out = run_span(&mut a, &d, 20.0, 30.0);
                assert!(out.iter().all(|o| o.quat.iter().chain(&o.sigma).all(|v| v.is_finite())));
            }
        }
    };
}

fn car_ekf() -> EkfSettings {
    let mut s = EkfSettings::default();
    s.aiding.gps_course_is_heading = true;
    s
}

fn car_es() -> EsSettings {
    let mut s = EsSettings::default();
    s.aiding.gps_course_is_heading = true;
    s
}

lifecycle_tests!(ekf, Ekf::new(car_ekf()).unwrap(), Ekf::new(EkfSettings::default()).unwrap());
lifecycle_tests!(eskf, Eskf::new(car_es()).unwrap(), Eskf::new(EsSettings::default()).unwrap());
lifecycle_tests!(
    mpo,
    Mpo::new(MpoSettings { filter: car_ekf(), ..Default::default() }).unwrap(),
    Mpo::new(MpoSettings { filter: car_ekf(), q_scale: 3.0, ..Default::default() }).unwrap()
);
lifecycle_tests!(
    esmpo,
    Esmpo::new(EsmpoSettings { filter: car_es(), ..Default::default() }).unwrap(),
    Esmpo::new(EsmpoSettings { filter: car_es(), q_scale: 2.0, ..Default::default() }).unwrap()
);
