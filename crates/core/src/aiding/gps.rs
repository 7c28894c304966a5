//! Turning raw accelerometer, magnetometer and GPS samples into the attitude measurements every
//! estimator uses: levelled roll/pitch with kinematic-acceleration compensation and a weight,
//! calibrated true heading, and GPS course. Shared by the EKF and the MPO so that they see the
//! same measurements and differ only in how they weigh them.

use crate::math::real::Real;
use super::gate::TimeoutGate;
use super::heading_sources::HeadingSourceSettings;
use nalgebra::{Matrix3, Vector3};

use crate::math::fmath::{cos, fabs, sin, sqrt};
use crate::model::measurement::{gps_course, kinematic_accel, magnetic_heading_sin_cos, tilt_from_accel, tilt_from_accel_near};
use crate::math::rotation::{wrap_2pi, wrap_pi, EulerTrig, SinCos};

/// How the body-frame velocity used for acceleration compensation is formed from GPS.
// The C interface (crates/ffi) hands this type to C as it is: hence a C layout.
#[repr(u32)]
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum BodyVelocity {
    /// `v_b = (V, 0, 0)` with `V` the GPS ground speed: a car without side slip. Insensitive to
    /// heading errors.
    Forward,
    /// `v_b = C_n^b v_n` at the GPS fix, held in body axes until the next fix: keeps the crab
    /// and climb components of an aircraft's ground velocity.
    FromGps,
}

/// Heading uncertainty (rad) when an aircraft's track starts the heading of a filter without a
/// magnetometer (crab up to ~15°, and more while taxiing); its GPS acceleration updates then
/// refine it.
pub const TRACK_AS_HEADING_SIGMA: Real = 0.5;

/// Settings shared by all estimators for forming measurements. Units in the field names' docs.
// The C interface (crates/ffi) hands this type to C as it is: hence a C layout.
#[repr(C)]
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct AidingSettings {
    /// Local gravity magnitude, m/s^2.
    pub gravity: Real,
    /// Skip the accelerometer update when `| |f_c| − g |` exceeds this, m/s^2.
    pub accel_reject: Real,
    /// Below the rejection bound the tilt noise is inflated by `1 + (dev / accel_soft)^2`, m/s^2.
    pub accel_soft: Real,
    /// Remove the kinematic acceleration estimated from GPS before levelling.
    pub accel_compensation: bool,
    /// The body velocity for the kinematic acceleration: "forward", `(V, 0, 0)` with `V` the GPS
    /// ground speed (a car without side slip), or "gps", the GPS velocity rotated into the body at
    /// each fix and held until the next (keeps an aircraft's crab and climb).
    pub body_velocity: BodyVelocity,
    /// GPS data older than this no longer aids (compensation and course), s.
    pub gps_timeout: Real,
    /// GPS course is used only above this ground speed, m/s.
    pub gps_min_speed: Real,
    /// The course over ground is the heading (a car); false for an aircraft in wind.
    pub gps_course_is_heading: bool,
    /// Magnetic declination added to the magnetic heading, rad (east positive).
    pub declination: Real,
    /// Without a magnetometer heading, the GPS track (the course over ground, above
    /// `gps_min_speed`) starts the heading within [`TRACK_AS_HEADING_SIGMA`], where the course is
    /// not a heading: an aircraft's track is its heading up to the crab angle, and its GPS
    /// acceleration in turns then refines it. Off where the track says nothing of the heading (a
    /// multicopter flies in any direction): the yaw then stays relative (`HEADING_UNINITIALISED`).
    pub track_starts_heading: bool,
    /// Harmonic (swinging) calibration `[A, B, C, D, E]`, rad, added to the magnetic heading ψ as
    /// `A + B sin ψ + C cos ψ + D sin 2ψ + E cos 2ψ`; zeros for none.
    pub heading_correction: [Real; 5],
    /// Use the magnetometer at all.
    pub use_mag: bool,
    /// Form the GPS acceleration measurement ([`VelocityDelta`]) at each fix.
    pub gps_accel_update: bool,
    /// Keep levelling on every accelerometer sample while GPS is fresh. Off for aircraft,
    /// whose turns and turbulence the per-sample compensation cannot follow: the GPS
    /// acceleration measurement then carries the tilt.
    pub accel_when_gps: bool,
    /// A GPS fix whose velocity change since the last accepted fix, as an acceleration, differs in
    /// norm from the accelerometer's over the same interval by more than this is a glitch and is
    /// not used (levelling, compensation, course, GPS acceleration), m/s^2; 0 disables the check.
    /// Norms, so that the test does not depend on the attitude estimate it protects.
    pub gps_max_accel_mismatch: Real,
    /// After fixes have been rejected for this long, s, the next one starts afresh: the rejected
    /// run may have been the truth and the accepted fix before it the glitch. Also the time after
    /// which the GPS along-track acceleration, set aside for disagreeing with the accelerometer,
    /// is used again.
    pub gps_glitch_recover: Real,
    /// A fix whose horizontal acceleration since the last accepted fix (its velocity change over
    /// the interval) differs in magnitude from the accelerometer's, rotated into NED with the
    /// estimate, by more than this many standard deviations (the GPS noise and the filter's tilt
    /// uncertainty) is a glitch: set aside whole (`GPS_REJECTED`), for the compensation, the
    /// course and the next fix's velocity change alike; a run of such fixes is accepted after
    /// `gps_glitch_recover`. Also the allowance, in standard deviations of the position noise,
    /// of the horizontal step test of a position-only receiver. 0 disables the first; the step
    /// test then allows `gps_max_accel_mismatch` alone.
    pub gps_gate_sigma: Real,
    /// Each fix describes the vehicle this long before its timestamp, s (the receiver's latency):
    /// the fix is compared with the estimate at its time of validity (the course with the heading
    /// then, the velocity change with the accelerometer over the same instants).
    pub gps_latency: Real,
    /// The receiver reports positions only (NMEA GGA): the velocity columns are ignored and the
    /// velocity is derived from successive positions, `(p_k − p_{k−1}) / Δt`, valid at the middle
    /// of the interval, its noise `√2 gps_position_noise / Δt`; its vertical part is not used.
    pub gps_velocity_from_positions: bool,
    /// Fix-to-fix (white) horizontal position noise of a position-only receiver, m: sets the
    /// weight of the velocity derived from positions (course and GPS acceleration) and of the
    /// levelling it compensates.
    pub gps_position_noise: Real,
    /// Whether to believe the magnetometer against the GPS course, and its online calibration.
    pub heading_sources: HeadingSourceSettings,
}

impl Default for AidingSettings {
    fn default() -> Self {
        Self {
            gravity: 9.80665,
            accel_reject: 2.0,
            accel_soft: 0.5,
            accel_compensation: true,
            body_velocity: BodyVelocity::FromGps,
            gps_timeout: 2.5,
            gps_min_speed: 3.0,
            gps_course_is_heading: false,
            declination: 0.0,
            track_starts_heading: false,
            heading_correction: [0.0; 5],
            use_mag: true,
            gps_accel_update: true,
            accel_when_gps: true,
            gps_max_accel_mismatch: 5.0,
            gps_glitch_recover: 3.0,
            gps_gate_sigma: 4.0,
            gps_latency: 0.0,
            gps_velocity_from_positions: false,
            gps_position_noise: 1.0,
            heading_sources: HeadingSourceSettings::default(),
        }
    }
}

impl AidingSettings {
    /// Whether the specific force `f` (m/s^2) can be levelled on: its norm within
    /// `accel_reject` of gravity. Roll and pitch from a sample in free fall or a shock are
    /// arbitrary (a zero reading gives roll 180°), so the estimators do not start from one.
    pub fn can_level(&self, f: &Vector3<Real>) -> bool {
        fabs(f.norm() - self.gravity) <= self.accel_reject
    }

    /// Whether a GPS fix starts the heading of a filter that has none: the course where it is the
    /// heading and the magnetometer is off, the track where `track_starts_heading`. (Where the
    /// course is the heading and the magnetometer on but silent, the course update starts it.)
    pub fn gps_starts_heading(&self) -> bool {
        if self.gps_course_is_heading { !self.use_mag } else { self.track_starts_heading }
    }

    /// Checks every value, naming the first invalid one.
    pub fn validate(&self) -> Result<(), &'static str> {
        self.heading_sources.validate()?;
        let finite = [
            (self.gravity, "gravity must be finite (m/s^2)"),
            (self.accel_reject, "accel_reject must be finite (m/s^2)"),
            (self.accel_soft, "accel_soft must be finite (m/s^2)"),
            (self.gps_timeout, "gps_timeout must be finite (s)"),
            (self.gps_min_speed, "gps_min_speed must be finite (m/s)"),
            (self.gps_max_accel_mismatch, "gps_max_accel_mismatch must be finite (m/s^2)"),
            (self.gps_glitch_recover, "gps_glitch_recover must be finite (s)"),
            (self.gps_gate_sigma, "gps_gate_sigma must be finite"),
            (self.gps_latency, "gps_latency must be finite (s)"),
            (self.gps_position_noise, "gps_position_noise must be finite (m)"),
        ];
        if let Some(&(_, msg)) = finite.iter().find(|(v, _)| !v.is_finite()) {
            return Err(msg);
        }
        if self.heading_correction.iter().any(|v| !v.is_finite()) {
            return Err("heading_correction must be 5 finite numbers (rad)");
        }
        // A declination beyond ±π rad is not an angle east of north but one given in degrees.
        if !(fabs(self.declination) <= crate::math::real::consts::PI) {
            return Err("declination must be within ±π rad (east positive; was it given in degrees?)");
        }
        if self.gravity <= 0.0 {
            return Err("gravity must be positive (m/s^2)");
        }
        if self.accel_reject <= 0.0 || self.accel_soft <= 0.0 {
            return Err("accel_reject and accel_soft must be positive (m/s^2)");
        }
        if self.gps_timeout <= 0.0 || self.gps_min_speed < 0.0 {
            return Err("gps_timeout must be positive (s) and gps_min_speed non-negative (m/s)");
        }
        if self.gps_max_accel_mismatch < 0.0 || self.gps_glitch_recover < 0.0 || self.gps_gate_sigma < 0.0 {
            return Err("gps_max_accel_mismatch (m/s^2), gps_glitch_recover (s) and gps_gate_sigma must be non-negative");
        }
        if self.gps_latency < 0.0 || self.gps_latency >= self.gps_timeout {
            return Err("gps_latency must be non-negative and below gps_timeout (s)");
        }
        if self.gps_position_noise <= 0.0 {
            return Err("gps_position_noise must be positive (m)");
        }
        Ok(())
    }
}

/// A roll/pitch measurement from the accelerometer.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Tilt {
    pub roll: Real,
    pub pitch: Real,
    /// Multiplier of the nominal tilt noise variance (≥ 1).
    pub variance_scale: Real,
    /// Whether GPS compensation was applied.
    pub compensated: bool,
}

/// A heading measurement from the GPS course, with its standard deviation scale `1/speed`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Course {
    pub yaw: Real,
    pub speed: Real,
    /// Noise of the velocity it comes from, m/s, when derived from positions; `None` for the
    /// receiver's velocity (the filters' `course_noise`).
    pub velocity_sigma: Option<Real>,
}

/// The GPS-derived state needed between fixes.
#[derive(Clone, Copy, Debug, Default)]
struct Fix {
    t: Real,
    speed: Real,
    course: Option<Real>,
    v_b: Vector3<Real>,
    /// Along-track acceleration averaged over the interval that ended at this fix, m/s^2.
    along_track: Real,
    /// Means over that interval of the along-track specific force and of the along-track
    /// component of the estimated gravity, m/s^2 (see [`Aiding::tilt`]).
    mean_f: Real,
    mean_g: Real,
    /// Whether the interval means exist (false at the first fix and after a GPS gap).
    has_window: bool,
    /// Noise of a velocity derived from positions, m/s (`None`: the receiver's).
    derived_sigma: Option<Real>,
    /// Variance of `along_track` from derived speeds, (m/s^2)^2 (0 for the receiver's).
    along_var: Real,
}

/// Sums over the current GPS interval, for the interval means of [`Fix`].
#[derive(Clone, Copy, Debug, Default)]
struct Window {
    sum_f: Real,
    sum_g: Real,
    n: u32,
    /// Sum of the specific force rotated into NED with the running estimate, m/s^2.
    sum_f_n: Vector3<Real>,
    n_f_n: u32,
}

/// The GPS acceleration measurement of one fix interval: over `(t_prev, t]` the mean NED
/// acceleration is exactly `(v_k − v_{k−1}) / Δt`, and the mean specific force is that minus
/// gravity, so with the specific force rotated by the estimate, `f̄_n`, the residual
/// `nu = (v_k − v_{k−1}) / Δt − g_n − f̄_n` equals `φ × f̄_n` for a small attitude error `φ`
/// (NED, the rotation that corrects the estimate). It observes tilt without any lag or
/// dependence on how the vehicle turned within the interval, and heading whenever the
/// vehicle accelerates horizontally.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct VelocityDelta {
    /// Residual, m/s^2 (NED).
    pub nu: Vector3<Real>,
    /// Mean specific force in NED over the interval, m/s^2.
    pub f_mean_n: Vector3<Real>,
    /// Interval length, s.
    pub dt: Real,
    /// Variance of each row's GPS part, m^2/s^4, when the velocities are derived from positions;
    /// `None` for the receiver's velocity (`2 (course_noise / dt)^2`).
    pub derived_var: Option<Real>,
    /// The weight of the vertical row, by which its residual is scaled and its row of the
    /// measurement matrix is to be: 1 for the receiver's velocity, 1/2 for velocities derived
    /// from positions, whose altitudes jitter twice as much as their horizontal positions (the
    /// row then carries four times the variance of the others).
    pub vertical_weight: Real,
}

impl VelocityDelta {
    /// The variance of each row, m^2/s^4, given the receiver's velocity noise `course_noise`
    /// (m/s) and the extra `accel_meas_noise` (m/s^2).
    pub fn variance(&self, course_noise: Real, accel_meas_noise: Real) -> Real {
        let gps = match self.derived_var {
            Some(v) => v,
            None => {
                let sv = course_noise / self.dt;
                2.0 * sv * sv
            }
        };
        gps + accel_meas_noise * accel_meas_noise
    }
}

/// Rate of change (rad/s) of the heading `atan2(C₁₀, C₀₀)` of the body x axis of `c_bn` turning
/// at the body rate `w`: `d(C e₁)/dt = C (w × e₁)`; 0 with the x axis (next to) vertical.
fn heading_rate(c_bn: &Matrix3<Real>, w: &Vector3<Real>) -> Real {
    let (n, e) = (c_bn[(0, 0)], c_bn[(1, 0)]);
    let dn = c_bn[(0, 1)] * w[2] - c_bn[(0, 2)] * w[1];
    let de = c_bn[(1, 1)] * w[2] - c_bn[(1, 2)] * w[1];
    let h2 = n * n + e * e;
    if h2 > 1e-6 { (n * de - e * dn) / h2 } else { 0.0 }
}

/// A velocity derived from positions ([`Aiding::derive_velocity`]).
enum Derived {
    /// Fewer than three positions since the start or the last restart.
    NotYet,
    /// The position stepped as no vehicle can.
    Jump,
    /// The velocity (m/s, NED), its time of validity (s) and noise (m/s).
    Velocity(Vector3<Real>, Real, Real),
}

/// Entries of the history kept for the fixes valid before their stamps (6 KB).
const HISTORY: usize = 128;

/// The estimate at one past instant, for a fix valid then.
#[derive(Clone, Copy, Debug, Default)]
struct Past {
    t: Real,
    /// Running sums, since the start, of the specific force in NED and of the samples summed.
    sum_f_n: Vector3<Real>,
    n: u64,
    /// Heading of the body x axis turned through by the estimate's own motion (the gyro), without
    /// its corrections and resets, rad: what carries a late course to its stamp.
    heading: Real,
}

/// A fixed-size ring of [`Past`] entries, one at most every `span / (HISTORY − 16)` s
/// ([`Aiding::history_span`]): no allocation, whatever the IMU rate.
#[derive(Clone, Copy, Debug)]
struct History {
    at: [Past; HISTORY],
    next: usize,
    len: usize,
    sum_f_n: Vector3<Real>,
    n: u64,
}

impl Default for History {
    fn default() -> Self {
        Self { at: [Past::default(); HISTORY], next: 0, len: 0, sum_f_n: Vector3::zeros(), n: 0 }
    }
}

impl History {
    fn latest(&self) -> Option<&Past> {
        (self.len > 0).then(|| &self.at[(self.next + HISTORY - 1) % HISTORY])
    }

    fn push(&mut self, t: Real, f_n: Option<Vector3<Real>>, heading: Real, spacing: Real) {
        if let Some(f) = f_n {
            self.sum_f_n += f;
            self.n += 1;
        }
        if self.latest().is_some_and(|p| t - p.t < spacing) {
            // Too close to the last entry: update it, so the newest sums are always there.
            let i = (self.next + HISTORY - 1) % HISTORY;
            self.at[i] = Past { t: self.at[i].t, sum_f_n: self.sum_f_n, n: self.n, heading };
            return;
        }
        self.at[self.next] = Past { t, sum_f_n: self.sum_f_n, n: self.n, heading };
        self.next = (self.next + 1) % HISTORY;
        self.len = (self.len + 1).min(HISTORY);
    }

    /// The newest entry at or before `t` (the oldest kept if none is that old).
    fn at_or_before(&self, t: Real) -> Option<&Past> {
        let mut found = None;
        for k in 1..=self.len {
            let p = &self.at[(self.next + HISTORY - k) % HISTORY];
            found = Some(p);
            if p.t <= t {
                break;
            }
        }
        found
    }

    /// The mean specific force in NED over `(t0, t1]`, if samples were summed then.
    fn mean_between(&self, t0: Real, t1: Real) -> Option<Vector3<Real>> {
        let (a, b) = (self.at_or_before(t0)?, self.at_or_before(t1)?);
        (b.n > a.n).then(|| (b.sum_f_n - a.sum_f_n) / (b.n - a.n) as Real)
    }

    /// The sums over `(t − lag, t]` with `t` the newest entry: what the accelerometer measured in
    /// the last `lag` s.
    fn tail(&self, lag: Real) -> (Vector3<Real>, u64) {
        match (self.latest(), self.latest().and_then(|p| self.at_or_before(p.t - lag))) {
            (Some(now), Some(then)) => (now.sum_f_n - then.sum_f_n, now.n - then.n),
            _ => (Vector3::zeros(), 0),
        }
    }
}

/// The NED displacement (m) from `a` to `b` (latitude, longitude in degrees, altitude in m), on
/// the WGS-84 ellipsoid's radii of curvature at `a`: exact to a few millimetres over the metres
/// between two fixes.
pub fn ned_displacement(a: &Vector3<Real>, b: &Vector3<Real>) -> Vector3<Real> {
    const A: Real = 6_378_137.0;
    const E2: Real = 6.694_379_990_14e-3;
    let deg = crate::math::real::consts::PI / 180.0;
    let s = sin(a[0] * deg);
    let w = sqrt(1.0 - E2 * s * s);
    let (r_lat, r_lon) = (A * (1.0 - E2) / (w * w * w) + a[2], (A / w + a[2]) * cos(a[0] * deg));
    let dlon = wrap_pi((b[1] - a[1]) * deg);
    Vector3::new((b[0] - a[0]) * deg * r_lat, dlon * r_lon, a[2] - b[2])
}

/// [`Aiding::fresh_at`] for a run of rejected fixes begun at `rejected_since`.
fn fresh_within(s: &AidingSettings, rejected_since: Option<Real>, t_fix: Real, t: Real) -> bool {
    let timeout = s.gps_timeout;
    t - t_fix <= timeout || rejected_since.is_some_and(|r| r - t_fix <= timeout && t - r <= timeout + s.gps_glitch_recover)
}

/// What a GPS fix yields for the estimators.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct GpsMeasurements {
    pub course: Option<Course>,
    pub velocity_delta: Option<VelocityDelta>,
    /// The fix was a glitch (`gps_max_accel_mismatch`; for a position-only receiver also a
    /// position step no vehicle makes) and was not used.
    pub rejected: bool,
}

#[derive(Clone, Copy, Debug)]
pub struct Aiding {
    pub settings: AidingSettings,
    fix: Option<Fix>,
    window: Window,
    last_vel: Option<(Real, Vector3<Real>)>,
    /// Time of the first fix of the current run of rejected ones.
    rejected_since: Option<Real>,
    /// The estimate's recent past, for fixes valid before their timestamp (`gps_latency`).
    history: History,
    /// The accelerometer's sums over the latency before the last accepted fix's timestamp.
    tail: (Vector3<Real>, u64),
    /// The heading turned through by the estimate's motion since the start (rad, wrapped).
    motion_heading: Real,
    /// The last two fixes' times of validity and positions (the newest second), for velocities
    /// derived from positions, and how many of them there are since the last restart.
    positions: [(Real, Vector3<Real>); 2],
    n_positions: usize,
    /// The last one or two positions refused by the step test since the last accepted one, in
    /// the same layout: a lasting step's first positions.
    candidates: [(Real, Vector3<Real>); 2],
    n_candidates: usize,
    /// The GPS along-track acceleration against the accelerometer's.
    along_gate: TimeoutGate,
}

impl Aiding {
    pub fn new(settings: AidingSettings) -> Self {
        Self {
            settings,
            fix: None,
            window: Window::default(),
            last_vel: None,
            rejected_since: None,
            history: History::default(),
            tail: (Vector3::zeros(), 0),
            motion_heading: 0.0,
            positions: [(0.0, Vector3::zeros()); 2],
            n_positions: 0,
            candidates: [(0.0, Vector3::zeros()); 2],
            n_candidates: 0,
            along_gate: TimeoutGate::default(),
        }
    }

    pub fn has_gps(&self) -> bool {
        self.last_vel.is_some() || self.n_positions > 0
    }

    /// Whether a GPS fix recent enough to aid at time `t` exists.
    pub fn gps_fresh(&self, t: Real) -> bool {
        self.fix.is_some_and(|f| t >= f.t && self.fresh_at(f.t, t))
    }

    /// Whether a fix valid at `t_fix` is still fresh at `t` (s): for `gps_timeout`, and through a
    /// run of rejected fixes that began while it was fresh, until `gps_timeout` plus
    /// `gps_glitch_recover` after the run began, so that the next good fix is measured against
    /// the last good one over the longer interval ([`accel_set_aside`](Self::accel_set_aside)
    /// says what the levelling does meanwhile).
    fn fresh_at(&self, t_fix: Real, t: Real) -> bool {
        fresh_within(&self.settings, self.rejected_since, t_fix, t)
    }

    /// Sets aside the fix at `stamp` (s) that [`on_gps`](Self::on_gps) just took, the aiding
    /// having been `before` before it: the filter found it a glitch (`gps_gate_sigma`). The fix
    /// counts in the run of rejected ones. Returns false, and sets nothing aside, once that run
    /// has lasted `gps_glitch_recover`: the fixes may then be the truth.
    pub fn set_aside(&mut self, before: &Aiding, stamp: Real) -> bool {
        let t = stamp - self.settings.gps_latency;
        let since = before.rejected_since.unwrap_or(t);
        if t - since >= self.settings.gps_glitch_recover {
            return false;
        }
        *self = *before;
        self.rejected_since = Some(since);
        true
    }

    /// Whether [`record`](Self::record) wants the IMU samples (and so the attitude) now.
    #[inline]
    pub fn wants_record(&self) -> bool {
        (self.settings.gps_accel_update && self.has_gps()) || self.history_span() > 0.0
    }

    /// Records one accelerometer sample `f` at `t` with the current estimate `c_bn`, reached by
    /// turning at the body rate `w` (rad/s) over the `dt` s since the previous sample: rotated
    /// into NED, the sample is added to the interval mean of the GPS acceleration measurement,
    /// and with a latency the heading turned through is kept for the fixes valid before their
    /// timestamps.
    #[inline]
    pub fn record(&mut self, t: Real, f: &Vector3<Real>, c_bn: &Matrix3<Real>, w: &Vector3<Real>, dt: Real) {
        let summed = self.settings.gps_accel_update && self.has_gps();
        let f_n = summed.then(|| c_bn * f);
        if let Some(f_n) = f_n {
            self.window.sum_f_n += f_n;
            self.window.n_f_n += 1;
        }
        let span = self.history_span();
        if span > 0.0 {
            // The motion alone, not the estimate's heading: a correction or a reset of the
            // heading (a refuted magnetometer, a restart) since a fix's time of validity is no
            // turn of the vehicle, and carried with the course it would be applied twice.
            self.motion_heading = wrap_pi(self.motion_heading + heading_rate(c_bn, w) * dt.max(0.0));
            self.history.push(t, f_n, self.motion_heading, span / (HISTORY - 16) as Real);
        }
    }

    /// How far back the history must reach, s: the latency, and for a velocity derived from
    /// positions the two fix intervals (each up to the timeout) its position test spans; 0 when
    /// every fix is valid at its stamp.
    fn history_span(&self) -> Real {
        let derived = if self.settings.gps_velocity_from_positions { 2.0 * self.settings.gps_timeout } else { 0.0 };
        self.settings.gps_latency + derived
    }

    /// The heading change of the estimate by its motion since `t` (rad), from the history.
    fn heading_change_since(&self, t: Real) -> Real {
        match (self.history.latest(), self.history.at_or_before(t)) {
            (Some(now), Some(then)) => wrap_pi(now.heading - then.heading),
            _ => 0.0,
        }
    }

    /// The velocity of a position-only receiver from its position `lla` valid at `t` (s) and the
    /// two before: the central difference `(p_k − p_{k−2}) / (t_k − t_{k−2})`, the chord of a
    /// constant-rate turn and so parallel to the velocity at the middle of the span, valid then,
    /// its horizontal noise `√2 σ / (t_k − t_{k−2})` (half that of `(p_k − p_{k−1}) / Δt`).
    ///
    /// Before that, the position step is tested ([`Self::steps_as_no_vehicle`]). A position that
    /// fails is not differenced with the accepted ones; it is held as a candidate, and the next
    /// position is tested against the accepted ones again, so that a single outlier costs one
    /// fix. Refused positions that agree among themselves (three of them, or two once the
    /// accepted ones are older than `gps_timeout`) are a lasting step (multipath): they become
    /// the positions differenced from then on. No velocity ever spans a step.
    fn derive_velocity(&mut self, t: Real, lla: &Vector3<Real>) -> Derived {
        let timeout = self.settings.gps_timeout;
        let fresh = |newest: Real| t - newest > 0.0 && t - newest <= timeout;
        if self.n_candidates > 0 && !fresh(self.candidates[1].0) {
            self.n_candidates = 0;
        }
        if self.n_positions > 0 && !fresh(self.positions[1].0) {
            self.positions = self.candidates;
            self.n_positions = self.n_candidates;
            self.n_candidates = 0;
        }
        if self.n_positions < 2 {
            self.positions = [self.positions[1], (t, *lla)];
            self.n_positions += 1;
            return Derived::NotYet;
        }
        if self.steps_as_no_vehicle(&self.positions, t, lla) {
            if !(self.n_candidates == 2 && !self.steps_as_no_vehicle(&self.candidates, t, lla)) {
                self.candidates = [self.candidates[1], (t, *lla)];
                self.n_candidates = (self.n_candidates + 1).min(2);
                return Derived::Jump;
            }
            self.positions = self.candidates;
        }
        self.n_candidates = 0;
        let [(t0, p0), (_, p1)] = self.positions;
        self.positions = [self.positions[1], (t, *lla)];
        let span = t - t0;
        let chord = ned_displacement(&p0, &p1) + ned_displacement(&p1, lla);
        Derived::Velocity(chord / span, t0 + 0.5 * span, crate::math::real::consts::SQRT_2 * self.settings.gps_position_noise / span)
    }

    /// Whether the position `lla` at `t` steps from the two positions `pts` (older first) as no
    /// vehicle can: the second difference of the three, an acceleration over the two intervals,
    /// disagrees in norm, or in the norm of its horizontal part, with the accelerometer's over
    /// the same span by more than `gps_max_accel_mismatch` (the horizontal part by more than
    /// `gps_gate_sigma` times the noise the positions give it, if larger; its vertical part is
    /// taken from the accelerometer, altitudes being too noisy); never with the test off.
    /// Norms, so that the test does not depend on the heading it protects.
    fn steps_as_no_vehicle(&self, pts: &[(Real, Vector3<Real>); 2], t: Real, lla: &Vector3<Real>) -> bool {
        let max = self.settings.gps_max_accel_mismatch;
        if max <= 0.0 {
            return false;
        }
        let [(t0, p0), (t1, p1)] = *pts;
        let (d1, d2) = (t1 - t0, t - t1);
        let (s1, s2) = (ned_displacement(&p0, &p1), ned_displacement(&p1, lla));
        let mut acc = (s2 / d2 - s1 / d1) * (2.0 / (d1 + d2));
        let g = self.settings.gravity;
        let f = self.history.mean_between(t0, t).unwrap_or(Vector3::new(0.0, 0.0, -g));
        acc[2] = f[2] + g;
        // The horizontal parts too: a horizontal step adds to the whole norm only at second order
        // beside gravity, while the position noise adds to the horizontal part at first order;
        // `gps_gate_sigma` standard deviations of it are allowed.
        let horizontal = |v: &Vector3<Real>| sqrt(v[0] * v[0] + v[1] * v[1]);
        let k = 2.0 / (d1 + d2);
        let (a0, a2) = (1.0 / d1, 1.0 / d2);
        let sd = self.settings.gps_position_noise * k * sqrt(a0 * a0 + (a0 + a2) * (a0 + a2) + a2 * a2);
        let max_h = max.max(self.settings.gps_gate_sigma * sd);
        fabs((acc - Vector3::new(0.0, 0.0, g)).norm() - f.norm()) > max || fabs(horizontal(&acc) - horizontal(&f)) > max_h
    }

    /// Records a GPS fix stamped `t` (s) with position `lla` (deg, deg, m) and NED velocity
    /// (m/s); `c_nb` is the current estimate of `C_n^b`. Returns the course (when the course is a
    /// heading and valid) and the GPS acceleration measurement (when the previous fix is recent
    /// and the interval has samples).
    pub fn on_gps(&mut self, t: Real, lla: &Vector3<Real>, v_ned: &Vector3<Real>, c_nb: &Matrix3<Real>) -> GpsMeasurements {
        let stamp = t;
        let t = t - self.settings.gps_latency;
        // Runs of rejected fixes are timed by the fixes' stamps less the latency, whatever the
        // time of validity of a velocity derived from positions.
        let now = t;
        let (t, v_ned, derived_sigma) = if self.settings.gps_velocity_from_positions {
            match self.derive_velocity(t, lla) {
                Derived::Velocity(v, t_valid, sigma) => (t_valid, v, Some(sigma)),
                Derived::NotYet => return GpsMeasurements::default(),
                Derived::Jump => {
                    self.rejected_since.get_or_insert(t);
                    return GpsMeasurements { rejected: true, ..Default::default() };
                }
            }
        } else {
            (t, *v_ned, None)
        };
        let v_ned = &v_ned;
        let speed = sqrt(v_ned[0] * v_ned[0] + v_ned[1] * v_ned[1] + v_ned[2] * v_ned[2]);
        let g_n = Vector3::new(0.0, 0.0, self.settings.gravity);
        let mut w = core::mem::take(&mut self.window);
        let lag = stamp - t;
        let tail = if lag > 0.0 { self.history.tail(lag) } else { (Vector3::zeros(), 0) };
        // The samples over the fix interval shifted back to the times of validity: those since
        // the last accepted fix's stamp, less the last `lag` s, plus the `lag` s before that stamp.
        let (sum_f_n, n_f_n) = if lag > 0.0 {
            let n = (i64::from(w.n_f_n) + self.tail.1 as i64 - tail.1 as i64).max(0);
            (w.sum_f_n + self.tail.0 - tail.0, n as u32)
        } else {
            (w.sum_f_n, w.n_f_n)
        };
        let max = self.settings.gps_max_accel_mismatch;
        if let Some((tp, vp)) = self.last_vel.filter(|&(tp, _)| max > 0.0 && t > tp && self.fresh_at(tp, t) && n_f_n > 0) {
            let mut a_gps = (v_ned - vp) / (t - tp) - g_n;
            let f_mean_n = sum_f_n / (n_f_n as Real);
            if derived_sigma.is_some() {
                // No vertical velocity from positions: the vertical as the accelerometer's.
                a_gps[2] = f_mean_n[2];
            }
            if fabs(a_gps.norm() - f_mean_n.norm()) > max {
                let since = *self.rejected_since.get_or_insert(now);
                if now - since < self.settings.gps_glitch_recover {
                    // The interval goes on to the next fix: keep what the accelerometer saw.
                    self.window = w;
                    return GpsMeasurements { rejected: true, ..Default::default() };
                }
                // Rejected for long enough: this fix starts afresh, measuring nothing yet.
                self.fix = None;
                self.last_vel = None;
                w = Window::default();
            }
        }
        // Two central differences apart share no position; across a rejected fix they share one,
        // and their difference has 3/2 the variance.
        let shared = if self.rejected_since.is_some() { 3.0 } else { 2.0 };
        let (settings, since) = (self.settings, self.rejected_since);
        let fresh = |t_fix: Real| fresh_within(&settings, since, t_fix, t);
        self.rejected_since = None;
        self.tail = tail;
        let velocity_delta = match self.last_vel {
            Some((tp, vp)) if self.settings.gps_accel_update && t > tp && fresh(tp) && n_f_n > 0 && w.n_f_n > 0 => {
                let dt = t - tp;
                let f_mean_n = sum_f_n / (n_f_n as Real);
                let mut nu = (v_ned - vp) / dt - g_n - f_mean_n;
                let derived_var = derived_sigma.map(|s| shared * s * s / (dt * dt));
                let vertical_weight = if derived_sigma.is_some() { 0.5 } else { 1.0 };
                if derived_sigma.is_some() {
                    nu[2] *= vertical_weight;
                }
                Some(VelocityDelta { nu, f_mean_n, dt, derived_var, vertical_weight })
            }
            _ => None,
        };
        self.last_vel = Some((t, *v_ned));
        // The vertical velocity from altitudes serves the GPS acceleration only (weighted there):
        // the speed, the course and the body velocity of the compensation are horizontal.
        let horizontal = Vector3::new(v_ned[0], v_ned[1], 0.0);
        let v_ned = if derived_sigma.is_some() { &horizontal } else { v_ned };
        let speed = if derived_sigma.is_some() { sqrt(v_ned[0] * v_ned[0] + v_ned[1] * v_ned[1]) } else { speed };
        let (mut along_track, mean_f, mean_g, has_window, along_var) = match self.fix {
            // Fixes further apart than the timeout say nothing about the present acceleration.
            Some(prev) if t - prev.t > 0.0 && fresh(prev.t) && w.n > 0 => {
                let n = w.n as Real;
                let dt = t - prev.t;
                let var = derived_sigma.map_or(0.0, |s| shared * s * s / (dt * dt));
                ((speed - prev.speed) / dt, w.sum_f / n, w.sum_g / n, true, var)
            }
            _ => (0.0, 0.0, 0.0, false, 0.0),
        };
        if has_window && max > 0.0 {
            // The along-track acceleration the accelerometer measured over the same interval: a
            // GPS value far from it (a glitch the norm test did not see, a noisy derived speed)
            // is not trusted for the compensation, which then keeps the accelerometer's.
            let measured = mean_f + mean_g;
            let d = along_track - measured;
            if !self.along_gate.pass(t, d * d, max, self.settings.gps_glitch_recover) {
                along_track = measured;
            }
        }
        let v_b = match self.settings.body_velocity {
            BodyVelocity::Forward => Vector3::new(speed, 0.0, 0.0),
            BodyVelocity::FromGps => c_nb * v_ned,
        };
        let course = gps_course(v_ned, self.settings.gps_min_speed);
        self.fix = Some(Fix { t, speed, course, v_b, along_track, mean_f, mean_g, has_window, derived_sigma, along_var });
        let course = if self.settings.gps_course_is_heading {
            // A course valid before the stamp is carried to it by the estimate's own heading
            // change since: the heading error it measures is the same.
            let lag = if stamp > t { self.heading_change_since(t) } else { 0.0 };
            course.map(|yaw| Course { yaw: if stamp > t { wrap_2pi(yaw + lag) } else { yaw }, speed, velocity_sigma: derived_sigma })
        } else {
            None
        };
        GpsMeasurements { course, velocity_delta, rejected: false }
    }

    /// The latest valid GPS course (rad), whether or not it is a heading; for initialisation.
    pub fn latest_course(&self, t: Real) -> Option<Real> {
        self.fix.filter(|f| t - f.t <= self.settings.gps_timeout).and_then(|f| f.course)
    }

    /// Roll/pitch from the accelerometer `f` (m/s^2) at time `t` with body rate `omega` (rad/s)
    /// and the current roll/pitch estimate (rad), or `None` when `|f_c|` is too far from
    /// gravity to be levelled on.
    ///
    /// The lateral and vertical kinematic acceleration is `ω × v_b`, known at once from the
    /// gyro. The along-track part is known from GPS only as an average over the last fix
    /// interval, up to 1.5 s old: used as it is, it lags and tilts pitch whenever the vehicle
    /// speeds up or brakes. So it is brought up to date with the accelerometer itself: along
    /// the track `a_u = f_u + g_u` (`g_u` the estimated gravity component), hence
    /// `a_u(t) = ā_u(GPS) + (f_u(t) − f̄_u) + (g_u(t) − ḡ_u)` over the same interval. The
    /// resulting measurement carries the interval-averaged pitch error, free of lag.
    pub fn tilt(&mut self, t: Real, omega: &Vector3<Real>, f: &Vector3<Real>, roll: Real, pitch: Real) -> Option<Tilt> {
        self.tilt_with(t, omega, f, roll, pitch, None)
    }

    /// [`tilt`](Self::tilt) with the levelled angles computed relative to `reference`, an
    /// attitude close to them (the estimate before the step): the same result to rounding,
    /// cheaper ([`tilt_from_accel_near`]).
    pub fn tilt_near(&mut self, t: Real, omega: &Vector3<Real>, f: &Vector3<Real>, roll: Real, pitch: Real, reference: &EulerTrig) -> Option<Tilt> {
        self.tilt_with(t, omega, f, roll, pitch, Some(reference))
    }

    /// Whether the accelerometer's tilt is set aside at `t` by design (`accel_when_gps` off while
    /// GPS is fresh), rather than rejected for a disturbance; and through a run of rejected fixes
    /// once the last good one is older than `gps_timeout` (for up to `gps_glitch_recover`): the
    /// tilt then coasts on the gyro, neither levelled on the raw accelerometer in a turn while
    /// the GPS is only wrong, not absent, nor compensated with a fix too old for it (a car's
    /// compensation carried on from the last good fix drifted in pitch by several degrees over
    /// a 3 s glitch).
    pub fn accel_set_aside(&self, t: Real) -> bool {
        let glitch_gap = self.rejected_since.is_some() && self.fix.is_some_and(|f| t - f.t > self.settings.gps_timeout);
        self.gps_fresh(t) && (!self.settings.accel_when_gps || glitch_gap)
    }

    fn tilt_with(&mut self, t: Real, omega: &Vector3<Real>, f: &Vector3<Real>, roll: Real, pitch: Real, reference: Option<&EulerTrig>) -> Option<Tilt> {
        if self.accel_set_aside(t) {
            return None;
        }
        let mut fc = *f;
        let mut compensated = false;
        // Variance of the compensation from a velocity derived from positions, (m/s^2)^2.
        let mut comp_var = 0.0;
        if self.settings.accel_compensation {
            if let Some(fix) = self.fix.filter(|x| t >= x.t && self.fresh_at(x.t, t)) {
                let speed = fix.v_b.norm();
                let mut along = fix.along_track;
                if speed > 0.5 {
                    let u = fix.v_b / speed;
                    let g = self.settings.gravity;
                    let g_b = Vector3::new(-sin(pitch), sin(roll) * cos(pitch), cos(roll) * cos(pitch)) * g;
                    let (f_u, g_u) = (f.dot(&u), g_b.dot(&u));
                    self.window.sum_f += f_u;
                    self.window.sum_g += g_u;
                    self.window.n += 1;
                    if fix.has_window {
                        along += (f_u - fix.mean_f) + (g_u - fix.mean_g);
                    }
                }
                let v_now = if fix.speed > 0.5 {
                    fix.v_b * ((fix.speed + along * (t - fix.t)).max(0.0) / fix.speed)
                } else {
                    fix.v_b
                };
                fc -= kinematic_accel(omega, &v_now, along);
                compensated = true;
                if let Some(sv) = fix.derived_sigma {
                    // The turn term `ω × v` carries the velocity's noise, the along-track term
                    // that of the difference of two derived speeds.
                    comp_var = omega.norm_squared() * sv * sv + fix.along_var;
                }
            }
        }
        let dev = fabs(fc.norm() - self.settings.gravity);
        if dev > self.settings.accel_reject {
            return None;
        }
        let (roll, pitch) = match reference {
            Some(r) => tilt_from_accel_near(&fc, r),
            None => tilt_from_accel(&fc),
        };
        let r = dev / self.settings.accel_soft;
        // An acceleration uncertainty of `accel_soft` doubles the variance, as a deviation does.
        let soft2 = self.settings.accel_soft * self.settings.accel_soft;
        Some(Tilt { roll, pitch, variance_scale: 1.0 + r * r + comp_var / soft2, compensated })
    }

    /// Calibrated true heading (rad, [0, 2π)) of the field `m` at the given roll and pitch.
    pub fn heading(&self, m: &Vector3<Real>, roll: Real, pitch: Real) -> Real {
        self.heading_sin_cos(m, SinCos::of(roll), SinCos::of(pitch))
    }

    /// [`heading`](Self::heading) from the sines and cosines of roll and pitch.
    #[inline]
    pub fn heading_sin_cos(&self, m: &Vector3<Real>, roll: SinCos, pitch: SinCos) -> Real {
        let psi = magnetic_heading_sin_cos(m, roll, pitch);
        if self.settings.heading_correction == [0.0; 5] {
            return wrap_2pi(psi + self.settings.declination);
        }
        let [a, b, c, d, e] = self.settings.heading_correction;
        let (s1, c1) = (sin(psi), cos(psi));
        let (s2, c2) = (2.0 * s1 * c1, c1 * c1 - s1 * s1);
        wrap_2pi(psi + a + b * s1 + c * c1 + d * s2 + e * c2 + self.settings.declination)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::math::kinematics::propagate_quat;
    use crate::math::rotation::{dcm_from_euler, dcm_from_quat, Euler};

    fn lla0() -> Vector3<Real> {
        Vector3::new(47.4, 8.5, 400.0)
    }

    #[test]
    fn compensation_levels_a_turning_car() {
        // A level car at 20 m/s turning at 0.3 rad/s: the accelerometer sees 6 m/s^2 sideways.
        let mut a = Aiding::new(AidingSettings { body_velocity: BodyVelocity::Forward, ..Default::default() });
        let g = 9.80665;
        let f = Vector3::new(0.0, 6.0, -g);
        let omega = Vector3::new(0.0, 0.0, 0.3);
        let raw = a.tilt(0.0, &omega, &f, 0.0, 0.0);
        assert!(raw.is_none() || raw.unwrap().roll.abs() > 0.3);
        a.on_gps(0.0, &lla0(), &Vector3::new(0.0, 20.0, 0.0), &Matrix3::identity());
        let t = a.tilt(0.5, &omega, &f, 0.0, 0.0).unwrap();
        assert!(t.compensated && t.roll.abs() < 1e-12 && t.pitch.abs() < 1e-12);
        assert!((t.variance_scale - 1.0).abs() < 1e-12);
        // Stale GPS stops aiding.
        let stale = a.tilt(10.0, &omega, &f, 0.0, 0.0);
        assert!(stale.map_or(true, |s| !s.compensated));
    }

    #[test]
    fn harmonic_correction_and_declination_are_added() {
        let s = AidingSettings {
            declination: 0.1,
            heading_correction: [0.01, 0.02, 0.03, 0.04, 0.05],
            ..Default::default()
        };
        let a = Aiding::new(s);
        let e = Euler::new(0.0, 0.0, 1.0);
        let m = dcm_from_euler(&e).transpose() * Vector3::new(20.0, 0.0, 40.0);
        let psi: Real = 1.0;
        let expected = psi + 0.01 + 0.02 * psi.sin() + 0.03 * psi.cos() + 0.04 * (2.0 * psi).sin()
            + 0.05 * (2.0 * psi).cos() + 0.1;
        assert!((a.heading(&m, 0.0, 0.0) - expected).abs() < 1e-12);
    }

    #[test]
    fn velocity_delta_observes_attitude_error() {
        // Constant NED acceleration; the estimate is off by a small rotation φ: the residual
        // must be φ × f̄_n.
        let a_n = Vector3::new(1.5, -2.0, 0.3);
        let g = 9.80665;
        let truth = dcm_from_euler(&Euler::new(0.2, -0.1, 0.7));
        let phi = Vector3::new(0.004, -0.003, 0.01);
        let est = (Matrix3::identity() - crate::math::rotation::skew(&phi)) * truth;
        let f_b = truth.transpose() * (a_n - Vector3::new(0.0, 0.0, g));
        let mut a = Aiding::new(AidingSettings { gravity: g, ..Default::default() });
        let v0 = Vector3::new(10.0, 0.0, 0.0);
        assert!(a.on_gps(0.0, &lla0(), &v0, &truth.transpose()).velocity_delta.is_none());
        for _ in 0..100 {
            a.record(0.0, &f_b, &est, &Vector3::zeros(), 0.0);
        }
        let d = a.on_gps(1.0, &lla0(), &(v0 + a_n), &truth.transpose()).velocity_delta.unwrap();
        let expected = phi.cross(&d.f_mean_n);
        // Equal to first order in φ: the remainder is about |φ|²|f|/2.
        assert!((d.nu - expected).norm() < 0.02 * expected.norm(), "{} vs {}", d.nu, expected);
    }

    #[test]
    fn course_only_when_it_is_a_heading() {
        let v = Vector3::new(10.0, 10.0, 0.0);
        let mut car = Aiding::new(AidingSettings { gps_course_is_heading: true, ..Default::default() });
        let c = car.on_gps(0.0, &lla0(), &v, &Matrix3::identity()).course.unwrap();
        assert!((c.yaw - crate::math::real::consts::FRAC_PI_4).abs() < 1e-12);
        let mut plane = Aiding::new(AidingSettings::default());
        assert!(plane.on_gps(0.0, &lla0(), &v, &Matrix3::identity()).course.is_none());
        assert!(plane.latest_course(0.5).is_some());
    }

    #[test]
    fn a_gps_glitch_is_rejected_and_the_run_recovers() {
        // Level and at rest: the accelerometer says no acceleration; a fix 72 m/s off is a glitch.
        let g = 9.80665;
        // A long timeout, so that the run of rejected fixes below is compared with the last good one.
        let mut a = Aiding::new(AidingSettings { gravity: g, gps_timeout: 10.0, ..Default::default() });
        let f_b = Vector3::new(0.0, 0.0, -g);
        let still = Vector3::new(10.0, 0.0, 0.0);
        let fix = |a: &mut Aiding, t: Real, v: Vector3<Real>| {
            for _ in 0..100 {
                a.record(t, &f_b, &Matrix3::identity(), &Vector3::zeros(), 0.01);
            }
            a.on_gps(t, &lla0(), &v, &Matrix3::identity())
        };
        assert!(!fix(&mut a, 0.0, still).rejected);
        assert!(fix(&mut a, 1.0, still).velocity_delta.is_some());
        let glitch = still + Vector3::new(72.0, 0.0, 0.0);
        let r = fix(&mut a, 2.0, glitch);
        assert!(r.rejected && r.course.is_none() && r.velocity_delta.is_none());
        // The next good fix is measured against the last accepted one, over both intervals.
        let d = fix(&mut a, 3.0, still).velocity_delta.unwrap();
        assert!((d.dt - 2.0).abs() < 1e-12 && d.nu.norm() < 1e-9, "{d:?}");
        // A lasting change (the glitch was the old fixes) is accepted after gps_glitch_recover.
        let moved = still + Vector3::new(60.0, 0.0, 0.0);
        assert!(fix(&mut a, 4.0, moved).rejected);
        assert!(fix(&mut a, 6.0, moved).rejected);
        let restart = fix(&mut a, 7.0, moved);
        assert!(!restart.rejected && restart.velocity_delta.is_none(), "{restart:?}");
        assert!(!fix(&mut a, 8.5, moved).rejected);
        // Off: nothing is rejected.
        let mut off = Aiding::new(AidingSettings { gravity: g, gps_max_accel_mismatch: 0.0, ..Default::default() });
        fix(&mut off, 0.0, still);
        assert!(!fix(&mut off, 1.0, glitch).rejected);
    }

    /// Accelerometer samples at 100 Hz over `(t0, t1]`, the vehicle level with attitude `c_bn`
    /// and specific force `f_b(t)`.
    fn samples(a: &mut Aiding, t0: Real, t1: Real, c_bn: &Matrix3<Real>, f_b: impl Fn(Real) -> Vector3<Real>) {
        let n = ((t1 - t0) * 100.0).round() as usize;
        for k in 1..=n {
            let t = t0 + k as Real * 0.01;
            a.record(t, &f_b(t), c_bn, &Vector3::zeros(), 0.01);
        }
    }

    /// The position `n` m north and `e` m east of [`lla0`].
    fn offset(n: Real, e: Real) -> Vector3<Real> {
        let p0 = lla0();
        let unit = ned_displacement(&p0, &Vector3::new(p0[0] + 1e-4, p0[1] + 1e-4, p0[2]));
        Vector3::new(p0[0] + 1e-4 * n / unit[0], p0[1] + 1e-4 * e / unit[1], p0[2])
    }

    #[test]
    fn ned_displacement_matches_the_ellipsoid() {
        // One arc-minute at 47.4° N, 400 m up, on WGS-84: of latitude 1853.09 m (meridian radius
        // 6 370 066.9 m there, plus the height), of longitude 1258.19 m (normal radius
        // 6 389 736.2 m plus the height, times cos φ).
        let p0 = lla0();
        let d = ned_displacement(&p0, &Vector3::new(p0[0] + 1.0 / 60.0, p0[1] + 1.0 / 60.0, p0[2] - 10.0));
        assert!((d[0] - 1853.09).abs() < 0.01 && (d[1] - 1258.19).abs() < 0.01 && (d[2] - 10.0).abs() < 1e-12, "{d}");
    }

    #[test]
    fn velocity_from_positions_is_derived_with_its_noise() {
        let s = AidingSettings { gps_velocity_from_positions: true, gps_course_is_heading: true, ..Default::default() };
        let g = s.gravity;
        let mut a = Aiding::new(s);
        let c = Matrix3::identity();
        let level = |_t: Real| Vector3::new(0.0, 0.0, -g);
        // The velocity columns are ignored: 6 m/s north, 8 m/s east from the positions.
        let junk = Vector3::new(99.0, -99.0, 99.0);
        let fix = |a: &mut Aiding, k: usize| {
            let t = k as Real;
            if k > 0 {
                samples(a, t - 1.0, t, &c, level);
            }
            a.on_gps(t, &offset(6.0 * t, 8.0 * t), &junk, &c)
        };
        // Three positions make the first velocity.
        for k in 0..2 {
            let m = fix(&mut a, k);
            assert!(m.course.is_none() && m.velocity_delta.is_none() && !m.rejected);
        }
        let course = fix(&mut a, 2).course.unwrap();
        assert!((course.yaw - (8.0 as Real).atan2(6.0)).abs() < 1e-5 && (course.speed - 10.0).abs() < 1e-3, "{course:?}");
        // Over two intervals: half the noise of one.
        assert!((course.velocity_sigma.unwrap() - s.gps_position_noise / (2 as Real).sqrt()).abs() < 1e-12);
        // Valid one interval back: the fix is as fresh as that.
        assert!(a.gps_fresh(1.0 + s.gps_timeout) && !a.gps_fresh(1.1 + s.gps_timeout));
        let d = fix(&mut a, 3).velocity_delta.unwrap();
        // Adjacent central differences share no position: the variance of their difference over
        // Δt is 2 (σ / (√2 · 2Δt))² · 4 / Δt² = σ² / Δt⁴.
        assert!(d.vertical_weight == 0.5 && d.nu.norm() < 1e-3 && (d.derived_var.unwrap() - 1.0).abs() < 1e-9, "{d:?}");
        assert!((d.variance(0.2, 0.05) - 1.0 - 0.0025).abs() < 1e-9);
    }

    #[test]
    fn a_position_step_no_vehicle_makes_is_rejected() {
        // North at 10 m/s; the receiver's fixes jump 30 m east for 5 s (multipath) and back.
        let s = AidingSettings { gps_velocity_from_positions: true, gps_course_is_heading: true, ..Default::default() };
        let g = s.gravity;
        let mut a = Aiding::new(s);
        let c = Matrix3::identity();
        let (mut rejected, mut derived) = (Vec::new(), Vec::new());
        for k in 0..16 {
            let t = k as Real;
            if k > 0 {
                samples(&mut a, t - 1.0, t, &c, |_| Vector3::new(0.0, 0.0, -g));
            }
            let east = if (5..10).contains(&k) { 30.0 } else { 0.0 };
            let m = a.on_gps(t, &offset(10.0 * t, east), &Vector3::zeros(), &c);
            if m.rejected {
                rejected.push(k);
            } else if let Some(c) = m.course {
                // Every velocity derived sees the true course, north.
                assert!(c.yaw.min(2.0 * crate::math::real::consts::PI - c.yaw) < 1e-4, "fix {k}: course {}", c.yaw);
                derived.push(k);
            }
        }
        // The step and the step back, each with the fix after it: the positions after a lasting
        // step are differenced among themselves once those before it are older than the
        // timeout, so no velocity spans a step.
        assert_eq!(rejected, vec![5, 6, 10, 11]);
        assert_eq!(derived, vec![2, 3, 4, 7, 8, 9, 12, 13, 14, 15]);
    }

    #[test]
    fn a_single_position_outlier_costs_one_fix() {
        // North at 10 m/s; one fix 30 m east. The next is differenced with the fixes before the
        // outlier, valid at the middle of their span.
        let s = AidingSettings { gps_velocity_from_positions: true, gps_course_is_heading: true, ..Default::default() };
        let g = s.gravity;
        let mut a = Aiding::new(s);
        let c = Matrix3::identity();
        let mut rejected = Vec::new();
        for k in 0..10 {
            let t = k as Real;
            if k > 0 {
                samples(&mut a, t - 1.0, t, &c, |_| Vector3::new(0.0, 0.0, -g));
            }
            let east = if k == 5 { 30.0 } else { 0.0 };
            let m = a.on_gps(t, &offset(10.0 * t, east), &Vector3::zeros(), &c);
            if m.rejected {
                rejected.push(k);
            } else if k >= 2 {
                let course = m.course.unwrap_or_else(|| panic!("fix {k}: no course"));
                assert!(course.yaw.min(2.0 * crate::math::real::consts::PI - course.yaw) < 1e-4 && (course.speed - 10.0).abs() < 1e-3, "fix {k}: {course:?}");
                if k == 6 {
                    // (p_6 − p_3) / 3 s: a third of √2 σ.
                    assert!((course.velocity_sigma.unwrap() - s.gps_position_noise * (2 as Real).sqrt() / 3.0).abs() < 1e-12);
                    assert!(a.gps_fresh(4.5 + s.gps_timeout) && !a.gps_fresh(4.6 + s.gps_timeout));
                }
            }
        }
        assert_eq!(rejected, vec![5]);
    }

    #[test]
    fn a_fix_set_aside_is_undone_and_a_lasting_run_is_accepted() {
        let g = 9.80665;
        let mut a = Aiding::new(AidingSettings { gravity: g, ..Default::default() });
        let f_b = Vector3::new(0.0, 0.0, -g);
        let v = Vector3::new(10.0, 0.0, 0.0);
        let fix = |a: &mut Aiding, t: Real, v: Vector3<Real>| {
            for _ in 0..100 {
                a.record(t, &f_b, &Matrix3::identity(), &Vector3::zeros(), 0.0);
            }
            a.on_gps(t, &lla0(), &v, &Matrix3::identity())
        };
        fix(&mut a, 0.0, v);
        fix(&mut a, 1.0, v);
        let before = a;
        assert!(!fix(&mut a, 2.0, v * 2.0).rejected);
        assert!(a.set_aside(&before, 2.0));
        // The next fix is measured against the one before the set-aside one.
        let d = fix(&mut a, 3.0, v).velocity_delta.unwrap();
        assert!((d.dt - 2.0).abs() < 1e-12 && d.nu.norm() < 1e-9, "{d:?}");
        // Set aside from 4 s on: each fix until gps_glitch_recover has passed, then no more.
        let recover = a.settings.gps_glitch_recover;
        let mut kept = Vec::new();
        for k in 4..10 {
            let before = a;
            fix(&mut a, k as Real, v * 2.0);
            if !a.set_aside(&before, k as Real) {
                kept.push(k);
            }
        }
        assert_eq!(kept[0] as Real, 4.0 + recover);
    }

    #[test]
    fn a_late_course_is_compared_with_the_heading_at_its_time() {
        // Turning at 0.2 rad/s; each fix describes the vehicle 0.5 s before its stamp.
        let rate = 0.2;
        let course_at = |latency: Real| {
            let s = AidingSettings { gps_course_is_heading: true, gps_latency: latency, ..Default::default() };
            let mut a = Aiding::new(s);
            for k in 1..=300 {
                let t = k as Real * 0.01;
                a.record(t, &Vector3::new(0.0, 0.0, -s.gravity), &dcm_from_euler(&Euler::new(0.0, 0.0, rate * t)), &Vector3::new(0.0, 0.0, rate), 0.01);
            }
            let psi = rate * 2.5;
            a.on_gps(3.0, &lla0(), &(Vector3::new(psi.cos(), psi.sin(), 0.0) * 10.0), &Matrix3::identity()).course.unwrap().yaw
        };
        // Carried to the stamp by the estimate's turn since: the heading at the stamp, 0.6 rad.
        assert!((course_at(0.5) - 0.6).abs() < 0.003, "{}", course_at(0.5));
        assert!((course_at(0.0) - 0.5).abs() < 1e-12);
    }

    #[test]
    fn a_heading_reset_since_a_late_course_is_not_carried_with_it() {
        // Straight north; 0.2 s after the course's time of validity the estimate's heading is
        // set 0.5 rad off (a refuted magnetometer's heading replaced, a restart): no turn.
        let s = AidingSettings { gps_course_is_heading: true, gps_latency: 0.5, ..Default::default() };
        let mut a = Aiding::new(s);
        for k in 1..=300 {
            let t = k as Real * 0.01;
            let yaw = if t > 2.7 { 0.5 } else { 0.0 };
            a.record(t, &Vector3::new(0.0, 0.0, -s.gravity), &dcm_from_euler(&Euler::new(0.0, 0.0, yaw)), &Vector3::zeros(), 0.01);
        }
        let c = a.on_gps(3.0, &lla0(), &Vector3::new(10.0, 0.0, 0.0), &Matrix3::identity()).course.unwrap();
        assert!(wrap_pi(c.yaw).abs() < 1e-12, "{}", c.yaw);
    }

    #[test]
    fn the_heading_rate_is_that_of_the_body_x_axis() {
        // Against the numerical derivative of atan2(C10, C00) along the exact rotation.
        let w = Vector3::new(0.3, -0.2, 0.5);
        let c0 = dcm_from_euler(&Euler::new(0.4, -0.3, 2.0));
        let h = 1e-6;
        let c1 = c0 * dcm_from_quat(&propagate_quat(&nalgebra::Quaternion::new(1.0, 0.0, 0.0, 0.0), &w, h));
        let heading = |c: &Matrix3<Real>| c[(1, 0)].atan2(c[(0, 0)]);
        let numeric = wrap_pi(heading(&c1) - heading(&c0)) / h;
        assert!((heading_rate(&c0, &w) - numeric).abs() < 1e-5, "{} vs {numeric}", heading_rate(&c0, &w));
    }

    #[test]
    fn a_late_velocity_change_is_compared_with_the_accelerometer_at_its_time() {
        // Level, accelerating north at 2 m/s^2 from t = 1.75 s; fixes 0.5 s late.
        let g = 9.80665;
        let accel = |t: Real| if t > 1.75 { 2.0 } else { 0.0 };
        let v_at = |t: Real| Vector3::new(2.0 * (t - 1.75).max(0.0), 0.0, 0.0);
        let residual = |latency: Real| {
            let s = AidingSettings { gravity: g, gps_latency: latency, ..Default::default() };
            let mut a = Aiding::new(s);
            let c = Matrix3::identity();
            let mut nu = Vector3::zeros();
            for k in 1..=3 {
                let t = k as Real;
                samples(&mut a, t - 1.0, t, &c, |t| Vector3::new(accel(t), 0.0, -g));
                if let Some(d) = a.on_gps(t, &lla0(), &v_at(t - 0.5), &c).velocity_delta {
                    nu = d.nu;
                }
            }
            nu
        };
        // Within the history's resolution (an entry every two samples here).
        assert!(residual(0.5).norm() < 0.06, "{}", residual(0.5));
        // Taken at its stamp, the fix lags the accelerometer by the latency.
        assert!((residual(0.0)[0] + 0.5).abs() < 0.03, "{}", residual(0.0));
    }

    #[test]
    fn the_gps_along_track_acceleration_must_agree_with_the_accelerometer() {
        // A speed jump of 8 m/s within one interval that the accelerometer does not show is not
        // used for the compensation; the level vehicle then levels as it is.
        let g = 9.80665;
        let s = AidingSettings { gravity: g, body_velocity: BodyVelocity::Forward, ..Default::default() };
        let mut a = Aiding::new(s);
        let c = Matrix3::identity();
        let f_b = Vector3::new(0.0, 0.0, -g);
        let omega = Vector3::zeros();
        let tilt_at = |a: &mut Aiding, t0: Real| {
            for k in 1..=100 {
                let t = t0 + k as Real * 0.01;
                a.record(t, &f_b, &c, &Vector3::zeros(), 0.01);
                a.tilt(t, &omega, &f_b, 0.0, 0.0);
            }
        };
        a.on_gps(0.0, &lla0(), &Vector3::new(10.0, 0.0, 0.0), &c);
        tilt_at(&mut a, 0.0);
        a.on_gps(1.0, &lla0(), &Vector3::new(10.0, 0.0, 0.0), &c);
        tilt_at(&mut a, 1.0);
        // The norm test lets it through (|(8, 0, −g)| − g = 2.9 m/s^2); the along-track test does not.
        assert!(!a.on_gps(2.0, &lla0(), &Vector3::new(18.0, 0.0, 0.0), &c).rejected);
        let t = a.tilt(2.5, &omega, &f_b, 0.0, 0.0).unwrap();
        assert!(t.compensated && t.pitch.abs() < 1e-9, "{t:?}");
    }
}
