//! The Rauch-Tung-Striebel smoother of the ESKF, for post-processing a whole log (non-causal:
//! every output row uses the samples after it as well as those before).
//!
//! The forward pass is the ESKF itself, unchanged. The backward pass runs on its error state:
//! at each IMU step `k` the filter's posterior `(q_k, b_k, P_k)` (after every measurement up to
//! the next IMU sample), its prediction to the next sample `(q⁻, b_k, P⁻ = Φ P_k Φᵀ + Q)` and
//! the smoothed state of the next sample give the smoothed error
//! `δx_k = G δx_{k+1}`, `G = P_k Φᵀ (P⁻)⁻¹`, `δx_{k+1} = x^s_{k+1} ⊖ x⁻` (the NED rotation
//! `log(q^s q⁻*)` and the bias difference), and the smoothed covariance
//! `P^s_k = P_k + G (P^s_{k+1} − P⁻) Gᵀ`, reported as the rows' `sigma`.
//!
//! Memory: the forward pass keeps a copy of the filter every `segment` IMU samples only; the
//! backward pass runs the filter again over one segment at a time, last first, from its copy,
//! keeping that segment's posteriors. With `segment = √n` both take `O(√n)` memory besides the
//! output rows, for about twice the filter's computation. The copies repeat the forward pass
//! exactly, so the result does not depend on `segment`.
//!
//! The smoothing stops at an IMU outage (the filter restarts there: nothing relates the two
//! runs) and before the filter's start; those rows and the last one of each run are the
//! filter's own.

use crate::math::real::Real;
use alloc::vec::Vec;
use nalgebra::{Matrix3, Matrix6, Quaternion, Vector3, Vector6};

use super::eskf::{propagate_covariance, transition, Eskf};
use super::{output_row, EsSettings};
use crate::driver::{run, run_with, Estimator, Output, Streams};
use crate::flags;
use crate::math::fmath::{ceil, sqrt};
use crate::math::kinematics::propagate_quat;
use crate::math::rotation::{dcm_from_quat, quat_exp, quat_log, EulerReference};

/// The filter's state that the backward pass needs at one IMU step.
#[derive(Clone, Copy, Debug)]
struct Posterior {
    initialised: bool,
    q: Quaternion<Real>,
    c_bn: Matrix3<Real>,
    bias: Vector3<Real>,
    p: Matrix6<Real>,
    /// The bias-corrected rate of the step, for the output lead.
    rate: Vector3<Real>,
}

impl Posterior {
    fn of(f: &Eskf) -> Self {
        Self { initialised: f.life.initialised, q: f.q, c_bn: f.c_bn, bias: f.bias, p: *f.covariance(), rate: f.rate }
    }
}

/// The smoothed state of one step.
#[derive(Clone, Copy, Debug)]
struct Smoothed {
    q: Quaternion<Real>,
    bias: Vector3<Real>,
    p: Matrix6<Real>,
}

/// Runs the filter and keeps, per output row, the posterior at the next IMU sample's
/// prediction (the rows' measurements and those before the next sample applied).
struct Recorder<'a> {
    f: &'a mut Eskf,
    posteriors: &'a mut Vec<Posterior>,
}

impl Estimator for Recorder<'_> {
    fn update_imu(&mut self, t: Real, gyro: &Vector3<Real>, accel: &Vector3<Real>) {
        if let Some(last) = self.posteriors.last_mut() {
            *last = Posterior::of(self.f);
        }
        self.f.update_imu(t, gyro, accel);
    }

    fn update_mag(&mut self, t: Real, mag: &Vector3<Real>) {
        self.f.update_mag(t, mag);
    }

    fn update_gps(&mut self, t: Real, lla: &Vector3<Real>, vel_ned: &Vector3<Real>) {
        self.f.update_gps(t, lla, vel_ned);
    }

    fn take_output(&mut self) -> Output {
        let o = self.f.take_output();
        self.posteriors.push(Posterior::of(self.f));
        o
    }
}

/// One backward step on the error state: the smoothed error `G δx_next` and covariance
/// `P + G (P^s_next − P⁻) Gᵀ` from the posterior covariance `p`, the cross-covariance
/// `cross = P Φᵀ` with the prediction, its covariance `p_pred`, the smoothed covariance
/// `ps_next` of the next step and its error `dx_next` from the prediction. Without bias states
/// (`bias` false, their variance zero) only the attitude block is smoothed. None when `p_pred`
/// is not positive definite.
pub(crate) fn rts_step(p: &Matrix6<Real>, cross: &Matrix6<Real>, p_pred: &Matrix6<Real>, ps_next: &Matrix6<Real>, dx_next: &Vector6<Real>, bias: bool) -> Option<(Vector6<Real>, Matrix6<Real>)> {
    let g = if bias {
        // G = cross P⁻⁻¹, from the Cholesky factor of P⁻: G ᵀ = P⁻⁻¹ crossᵀ.
        p_pred.cholesky()?.solve(&cross.transpose()).transpose()
    } else {
        let inv = p_pred.fixed_view::<3, 3>(0, 0).into_owned().cholesky()?.inverse();
        let mut g = Matrix6::zeros();
        g.fixed_view_mut::<3, 3>(0, 0).copy_from(&(cross.fixed_view::<3, 3>(0, 0) * inv));
        g
    };
    let dx = g * dx_next;
    let ps = p + g * (ps_next - p_pred) * g.transpose();
    Some((dx, (ps + ps.transpose()) * 0.5))
}

/// The smoothed state of step `k` from its posterior `post`, the gyro sample `gyro` of the next
/// step `dt` s later and that step's smoothed state `next`; the posterior itself when the step
/// cannot be smoothed.
fn smooth_step(s: &EsSettings, post: &Posterior, gyro: &Vector3<Real>, dt: Real, next: &Smoothed) -> Smoothed {
    // The filter's prediction, as it made it (none for a repeated timestamp).
    let (q_pred, p_pred, phi) = if dt > 0.0 {
        (propagate_quat(&post.q, &(gyro - post.bias), dt), propagate_covariance(&post.p, s, &post.c_bn, dt), transition(&post.c_bn, dt))
    } else {
        (post.q, post.p, Matrix6::identity())
    };
    let rot = quat_log(&(next.q * q_pred.conjugate()));
    let db = next.bias - post.bias;
    let dx_next = Vector6::new(rot[0], rot[1], rot[2], db[0], db[1], db[2]);
    let filtered = Smoothed { q: post.q, bias: post.bias, p: post.p };
    let Some((dx, ps)) = rts_step(&post.p, &(post.p * phi.transpose()), &p_pred, &next.p, &dx_next, s.noise.gyro_bias) else {
        return filtered;
    };
    if !(dx.iter().chain(ps.iter()).all(|v| v.is_finite())) {
        return filtered;
    }
    let q = quat_exp(&Vector3::new(dx[0], dx[1], dx[2])) * post.q;
    let bias = if s.noise.gyro_bias { post.bias + Vector3::new(dx[3], dx[4], dx[5]) } else { post.bias };
    Smoothed { q: q * (1.0 / q.norm()), bias, p: ps }
}

/// What [`smooth`] did.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct SmoothStats {
    /// IMU samples per segment of the backward pass.
    pub segment: usize,
    /// Copies of the filter kept by the forward pass (the segments).
    pub checkpoints: usize,
}

/// Smooths the ESKF with `settings` over the whole log `streams`, one row per IMU sample into
/// `out` (`out.len()` = the IMU samples), keeping a copy of the filter every `segment` IMU
/// samples (0: `√n`). The rows' flags are the filter's; magnetometer and GPS samples after the
/// last IMU sample change no row and are not used.
pub fn smooth(settings: EsSettings, streams: &Streams<'_>, segment: usize, out: &mut [Output]) -> Result<SmoothStats, &'static str> {
    let n = streams.t_imu.len();
    assert_eq!(out.len(), n);
    let mut f = Eskf::new(settings)?;
    if n == 0 {
        return Ok(SmoothStats::default());
    }
    let segment = if segment == 0 { (ceil(sqrt(n as Real)) as usize).max(1) } else { segment.min(n) };
    let t_last = streams.t_imu[n - 1];
    // Segment `c` holds the IMU rows [a, b) and the other samples processed between the
    // prediction of row a and that of row b: exactly those of one uninterrupted run.
    let bounds = |c: usize| (c * segment, ((c + 1) * segment).min(n));
    let part = |a: usize, b: usize| {
        let sel = |ts: &[Real]| {
            let lo = if a == 0 { 0 } else { ts.partition_point(|&x| x < streams.t_imu[a]) };
            let hi = if b == n { ts.partition_point(|&x| x <= t_last) } else { ts.partition_point(|&x| x < streams.t_imu[b]) };
            (lo, hi)
        };
        let ((am, bm), (ag, bg)) = (sel(streams.t_mag), sel(streams.t_gps));
        Streams {
            t_imu: &streams.t_imu[a..b],
            imu: &streams.imu[a..b],
            t_mag: &streams.t_mag[am..bm],
            mag: &streams.mag[am..bm],
            t_gps: &streams.t_gps[ag..bg],
            gps: &streams.gps[ag..bg],
        }
    };
    let segments = n.div_ceil(segment);
    let mut checkpoints = Vec::with_capacity(segments);
    for c in 0..segments {
        let (a, b) = bounds(c);
        checkpoints.push(f.clone());
        run(&mut f, &part(a, b), &mut out[a..b]);
    }
    let mut posteriors = Vec::with_capacity(segment);
    let mut next: Option<Smoothed> = None;
    let mut reference = EulerReference::default();
    for c in (0..segments).rev() {
        let (a, b) = bounds(c);
        let mut f = checkpoints.pop().expect("one copy per segment");
        posteriors.clear();
        run_with(&mut Recorder { f: &mut f, posteriors: &mut posteriors }, &part(a, b), |_| {});
        // The samples after the segment's last IMU sample belong to its last row.
        if let Some(last) = posteriors.last_mut() {
            *last = Posterior::of(&f);
        }
        for k in (a..b).rev() {
            let post = &posteriors[k - a];
            if !post.initialised {
                next = None;
                continue;
            }
            // The filter predicted row k + 1 from this posterior unless it restarted there.
            let linked = k + 1 < n && out[k + 1].flags & (flags::IMU_GAP | flags::NOT_INITIALISED) == 0;
            let sm = match next.filter(|_| linked) {
                Some(nx) => {
                    let g = &streams.imu[k + 1];
                    smooth_step(&settings, post, &Vector3::new(g[0], g[1], g[2]), streams.t_imu[k + 1] - streams.t_imu[k], &nx)
                }
                None => Smoothed { q: post.q, bias: post.bias, p: post.p },
            };
            let c_bn = dcm_from_quat(&sm.q);
            out[k] = output_row(&sm.q, &c_bn, &post.rate, settings.output_lead, &sm.bias, &sm.p, &mut reference, out[k].flags);
            next = Some(sm);
        }
    }
    Ok(SmoothStats { segment, checkpoints: segments })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::filter::error_state::eskf::tests::{inclination, normal, rms, tumbling, Run};
    use crate::math::rotation::quat_angle_between;
    use nalgebra::{DMatrix, DVector, Matrix2x6};
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    fn streams(r: &Run) -> Streams<'_> {
        Streams { t_imu: &r.t, imu: &r.imu, t_mag: &r.t, mag: &r.mag, t_gps: &[], gps: &[] }
    }

    /// The backward step against an independent computation: on a linear-Gaussian system the
    /// Kalman filter followed by [`rts_step`] gives the mean and marginal covariances of the
    /// joint posterior of all states, solved here densely from its information form.
    #[test]
    fn rts_step_gives_the_batch_posterior_of_a_linear_gaussian_system() {
        let mut rng = ChaCha8Rng::seed_from_u64(21);
        let n = 12;
        let rnd = |rng: &mut ChaCha8Rng, s: Real| Matrix6::from_fn(|_, _| rng.gen_range(-s..s));
        let phis: Vec<Matrix6<Real>> = (0..n).map(|_| Matrix6::identity() + rnd(&mut rng, 0.2)).collect();
        let hs: Vec<Matrix2x6<Real>> = (0..n).map(|_| Matrix2x6::from_fn(|_, _| rng.gen_range(-1.0..1.0))).collect();
        let a = rnd(&mut rng, 1.0);
        let q = a * a.transpose() * 0.05 + Matrix6::identity() * 0.01;
        let r = nalgebra::Matrix2::new(0.2, 0.05, 0.05, 0.3);
        let p0 = Matrix6::identity() * 2.0;
        let m0 = Vector6::from_fn(|_, _| rng.gen_range(-1.0..1.0));
        let ys: Vec<nalgebra::Vector2<Real>> = (0..n).map(|_| nalgebra::Vector2::new(normal(&mut rng), normal(&mut rng))).collect();
        // Forward: x_{k+1} = Φ_k x_k + w, y_k = H_k x_k + v.
        let (mut xf, mut pf, mut xp, mut pp) = (vec![], vec![], vec![], vec![]);
        let (mut x, mut p) = (m0, p0);
        for k in 0..n {
            if k > 0 {
                x = phis[k - 1] * x;
                p = phis[k - 1] * p * phis[k - 1].transpose() + q;
            }
            xp.push(x);
            pp.push(p);
            let s = hs[k] * p * hs[k].transpose() + r;
            let gain = p * hs[k].transpose() * s.try_inverse().unwrap();
            x += gain * (ys[k] - hs[k] * x);
            p = (Matrix6::identity() - gain * hs[k]) * p;
            xf.push(x);
            pf.push(p);
        }
        // Backward with the smoother's step.
        let mut xs = vec![xf[n - 1]; n];
        let mut ps = vec![pf[n - 1]; n];
        for k in (0..n - 1).rev() {
            let (dx, pk) = rts_step(&pf[k], &(pf[k] * phis[k].transpose()), &pp[k + 1], &ps[k + 1], &(xs[k + 1] - xp[k + 1]), true).unwrap();
            xs[k] = xf[k] + dx;
            ps[k] = pk;
        }
        // The batch: minimise the sum of all squared, weighted residuals over the 6n states.
        let dim = 6 * n;
        let mut info = DMatrix::<Real>::zeros(dim, dim);
        let mut eta = DVector::<Real>::zeros(dim);
        let mut add = |rows: &[(usize, DMatrix<Real>)], w: &DMatrix<Real>, y: &DVector<Real>| {
            for (i, ai) in rows {
                for (j, aj) in rows {
                    let blk = ai.transpose() * w * aj;
                    let mut v = info.view_mut((6 * i, 6 * j), (6, 6));
                    v += blk;
                }
                let mut e = eta.rows_mut(6 * i, 6);
                e += ai.transpose() * w * y;
            }
        };
        let dm = |m: &Matrix6<Real>| DMatrix::from_iterator(6, 6, m.iter().copied());
        add(&[(0, DMatrix::identity(6, 6))], &dm(&p0.try_inverse().unwrap()), &DVector::from_iterator(6, m0.iter().copied()));
        let qi = dm(&q.try_inverse().unwrap());
        for k in 0..n - 1 {
            add(&[(k + 1, DMatrix::identity(6, 6)), (k, -dm(&phis[k]))], &qi, &DVector::zeros(6));
        }
        let ri = DMatrix::from_iterator(2, 2, r.try_inverse().unwrap().iter().copied());
        for k in 0..n {
            add(&[(k, DMatrix::from_iterator(2, 6, hs[k].iter().copied()))], &ri, &DVector::from_iterator(2, ys[k].iter().copied()));
        }
        let cov = info.clone().try_inverse().unwrap();
        let mean = &cov * &eta;
        for k in 0..n {
            let mk = mean.rows(6 * k, 6);
            let ck = cov.view((6 * k, 6 * k), (6, 6));
            assert!((xs[k] - mk).norm() < 1e-9 * (1.0 + mk.norm()), "mean at {k}: {} vs {mk}", xs[k]);
            assert!((ps[k] - ck).norm() < 1e-9 * ck.norm(), "covariance at {k}");
        }
    }

    /// A tumbling run with the magnetometer and an IMU outage of 2 s at 250 s.
    fn with_outage() -> Run {
        let mut r = tumbling(40_000, 0.01, Vector3::new(0.01, -0.01, 0.005), 60.0, 31);
        for t in &mut r.t[25_000..] {
            *t += 2.0;
        }
        r
    }

    #[test]
    fn smoother_is_more_accurate_within_its_sigma_and_ends_at_the_filter() {
        let r = with_outage();
        let n = r.t.len();
        let mut filtered = vec![Output::default(); n];
        run(&mut Eskf::new(EsSettings::default()).unwrap(), &streams(&r), &mut filtered);
        let mut smoothed = vec![Output::default(); n];
        let st = smooth(EsSettings::default(), &streams(&r), 0, &mut smoothed).unwrap();
        assert_eq!(st, SmoothStats { segment: 200, checkpoints: 200 });
        // The last row of each run is the filter's: nothing comes after it.
        assert!(filtered[24_999].flags & flags::IMU_GAP == 0 && filtered[25_000].flags & flags::IMU_GAP != 0);
        for k in [24_999, n - 1] {
            let (a, b) = (&smoothed[k], &filtered[k]);
            assert!(a.quat.iter().zip(&b.quat).chain(a.sigma.iter().zip(&b.sigma)).chain(a.gyro_bias.iter().zip(&b.gyro_bias)).all(|(x, y)| (x - y).abs() < 1e-12), "row {k}: {a:?} vs {b:?}");
        }
        let mut worse = 0;
        for (a, b) in smoothed.iter().zip(&filtered) {
            assert_eq!(a.flags, b.flags);
            assert!(a.quat.iter().chain(&a.sigma).chain(&a.gyro_bias).all(|v| v.is_finite()));
            worse += (0..3).filter(|&i| a.sigma[i] > b.sigma[i] * (1.0 + 1e-9)).count();
        }
        assert_eq!(worse, 0, "rows with a smoothed sigma above the filter's");
        for (what, name) in [(quat_angle_between as fn(&Quaternion<Real>, &Quaternion<Real>) -> Real, "total"), (inclination, "inclination")] {
            let (ef, es) = (rms(&filtered, &r.truth, 1000, what), rms(&smoothed, &r.truth, 1000, what));
            eprintln!("{name}: filter {:.3}°, smoother {:.3}°", ef.to_degrees(), es.to_degrees());
            assert!(es < 0.8 * ef, "{name}: smoother {es} vs filter {ef}");
        }
        // The smoothed sigma is consistent with the smoothed error (within a factor of a few for
        // this nonlinear filter with unmodelled motion).
        let ratio = rms(&smoothed, &r.truth, 1000, inclination) / (smoothed[1000..].iter().map(|o| o.sigma[0].powi(2) + o.sigma[1].powi(2)).sum::<Real>() / (n - 1000) as Real).sqrt();
        assert!(ratio > 0.1 && ratio < 10.0, "error / sigma {ratio}");
    }

    #[test]
    fn memory_grows_with_the_square_root_of_the_log() {
        // √n copies of the filter and √n posteriors, against n posteriors for a backward pass
        // that kept them all: four times the log takes twice the memory.
        let memory = |n: usize| {
            let k = (n as Real).sqrt().ceil() as usize;
            (n.div_ceil(k) * core::mem::size_of::<Eskf>() + k * core::mem::size_of::<Posterior>(), n * core::mem::size_of::<Posterior>())
        };
        let (hour, full) = memory(360_000);
        let (four_hours, _) = memory(4 * 360_000);
        eprintln!("an hour at 100 Hz: {hour} bytes checkpointed, {full} bytes kept whole");
        assert!(hour < 8_000_000 && 20 * hour < full);
        assert!(four_hours < 2 * hour + hour / 50);
    }

    #[test]
    fn checkpointed_backward_pass_equals_the_full_memory_one() {
        let r = with_outage();
        let n = r.t.len();
        let mut full = vec![Output::default(); n];
        assert_eq!(smooth(EsSettings::default(), &streams(&r), n, &mut full).unwrap().checkpoints, 1);
        for segment in [1, 37, 5000] {
            let mut part = vec![Output::default(); n];
            smooth(EsSettings::default(), &streams(&r), segment, &mut part).unwrap();
            assert_eq!(part, full, "segment {segment}");
        }
        // Without bias states the attitude alone is smoothed.
        let mut s = EsSettings::default();
        s.noise.gyro_bias = false;
        let mut a = vec![Output::default(); n];
        let mut b = vec![Output::default(); n];
        smooth(s, &streams(&r), 0, &mut a).unwrap();
        run(&mut Eskf::new(s).unwrap(), &streams(&r), &mut b);
        assert!(a.iter().zip(&b).all(|(x, y)| x.gyro_bias == y.gyro_bias && x.quat.iter().all(|v| v.is_finite())));
        assert!(rms(&a, &r.truth, 1000, inclination) < rms(&b, &r.truth, 1000, inclination));
    }
}
