//! C interface of the mpo-ahrs core.
//!
//! The estimator lives in caller-provided storage (`MpoAhrs`, a plain struct of fixed size the
//! caller declares statically, on the stack or in its own allocation): no call allocates, and
//! without the `std` feature the library uses neither std nor an allocator. Every call returns a
//! status (`MPO_AHRS_OK` or a negative `MPO_AHRS_ERR_*`); a refused sample leaves the estimator
//! as it was, and `mpo_ahrs_last_error` says why in words.
//!
//! Call order: `mpo_ahrs_settings_default` (kind and vehicle preset), change settings,
//! `mpo_ahrs_init`; then per sample `mpo_ahrs_update_imu` (or `_imu_dt`), `mpo_ahrs_update_mag`,
//! `mpo_ahrs_update_gps` in time order and `mpo_ahrs_output` after each IMU sample;
//! `mpo_ahrs_release` at the end (it frees the MPOs' heap memory; a no-op otherwise), and
//! `mpo_ahrs_state_release` for a state taken from an MPO.
//!
//! Conventions as in the core: NED navigation frame, FRD body frame, Z-Y-X Euler angles,
//! Hamilton quaternions scalar first, body-to-NED; SI units (rad, rad/s, m/s^2, m/s, s).
#![cfg_attr(not(feature = "std"), no_std)]

use mpo_ahrs_core::math::real::Real;
use core::ffi::{c_char, CStr};
use core::fmt::Write;
use core::mem::{align_of, size_of};
use core::ptr;

use mpo_ahrs_core::aiding::gps::{AidingSettings, BodyVelocity};
use mpo_ahrs_core::driver::{Estimator, Output};
use mpo_ahrs_core::filter::error_state::eskf::Eskf;
use mpo_ahrs_core::filter::error_state::EsSettings;
use mpo_ahrs_core::filter::euler::ekf::Ekf;
use mpo_ahrs_core::filter::euler::FilterSettings;
use mpo_ahrs_core::filter::lifecycle::State;
use mpo_ahrs_core::flags;
use mpo_ahrs_core::model::noise::NoiseSettings;
use mpo_ahrs_core::presets::Vehicle;
#[cfg(feature = "std")]
use mpo_ahrs_core::filter::error_state::esmpo::{Esmpo, EsmpoSettings};
#[cfg(feature = "std")]
use mpo_ahrs_core::filter::euler::mpo::{Mpo, MpoSettings};
use nalgebra::Vector3;

/// The Euler-angle extended Kalman filter.
pub const MPO_AHRS_EKF: u32 = 0;
/// The error-state (quaternion) Kalman filter: every attitude.
pub const MPO_AHRS_ESKF: u32 = 1;
/// The Euler-angle Model Predictive Observer (the library built with the `std` feature only).
pub const MPO_AHRS_MPO: u32 = 2;
/// The error-state Model Predictive Observer (the library built with the `std` feature only).
pub const MPO_AHRS_ESMPO: u32 = 3;

/// Success.
pub const MPO_AHRS_OK: i32 = 0;
/// A pointer argument was NULL.
pub const MPO_AHRS_ERR_NULL: i32 = -1;
/// The `MpoAhrs` was not set up by a successful `mpo_ahrs_init` (or was released).
pub const MPO_AHRS_ERR_UNINITIALISED: i32 = -2;
/// A setting is out of range (`mpo_ahrs_last_error` names it).
pub const MPO_AHRS_ERR_SETTINGS: i32 = -3;
/// The vehicle preset name is not one of `mpo_ahrs_preset_name`'s.
pub const MPO_AHRS_ERR_PRESET: i32 = -4;
/// The estimator kind is unknown, or not in this build (the MPOs need the `std` feature).
pub const MPO_AHRS_ERR_KIND: i32 = -5;
/// A sample has a non-finite value or a time that does not increase; it was not used.
pub const MPO_AHRS_ERR_INPUT: i32 = -6;
/// The estimator has not started (no accelerometer sample levelled yet): no heading to set.
pub const MPO_AHRS_ERR_NOT_STARTED: i32 = -7;
/// The state is not one taken by `mpo_ahrs_get_state` from an estimator of the same kind and
/// settings.
pub const MPO_AHRS_ERR_STATE: i32 = -8;

// Status flag bits of `Output::flags` (`MpoAhrsOutput` in C) (the core's `flags`; checked equal below).
/// The accelerometer's tilt corrected the attitude.
pub const MPO_AHRS_FLAG_ACCEL_USED: u32 = 1 << 0;
/// The accelerometer was set aside (norm far from g, or recovering from that).
pub const MPO_AHRS_FLAG_ACCEL_REJECTED: u32 = 1 << 1;
/// The accelerometer's tilt failed the innovation gate.
pub const MPO_AHRS_FLAG_ACCEL_GATED: u32 = 1 << 2;
/// The magnetic heading corrected the heading.
pub const MPO_AHRS_FLAG_MAG_USED: u32 = 1 << 3;
/// The magnetic heading failed the innovation gate.
pub const MPO_AHRS_FLAG_MAG_GATED: u32 = 1 << 4;
/// The GPS course corrected the heading.
pub const MPO_AHRS_FLAG_COURSE_USED: u32 = 1 << 5;
/// The GPS course failed the innovation gate.
pub const MPO_AHRS_FLAG_COURSE_GATED: u32 = 1 << 6;
/// Euler-angle filters: pitch next to ±90°.
pub const MPO_AHRS_FLAG_PITCH_SATURATED: u32 = 1 << 7;
/// No heading source seen yet (nor a heading set): yaw is arbitrary.
pub const MPO_AHRS_FLAG_HEADING_UNINITIALISED: u32 = 1 << 8;
/// The GPS-known kinematic acceleration was removed before levelling.
pub const MPO_AHRS_FLAG_ACCEL_COMPENSATED: u32 = 1 << 9;
/// MPOs: a gain computation failed, the previous gain stayed in force.
pub const MPO_AHRS_FLAG_GAIN_FAILED: u32 = 1 << 10;
/// Not started: waiting for an accelerometer sample close to g.
pub const MPO_AHRS_FLAG_NOT_INITIALISED: u32 = 1 << 11;
/// The GPS acceleration corrected the attitude.
pub const MPO_AHRS_FLAG_GPS_ACCEL_USED: u32 = 1 << 12;
/// The GPS acceleration failed the innovation gate.
pub const MPO_AHRS_FLAG_GPS_ACCEL_GATED: u32 = 1 << 13;
/// Error-state filters: rest detected, the gyro measured its bias.
pub const MPO_AHRS_FLAG_REST: u32 = 1 << 14;
/// The magnetometer disagreed with the learned field and was not used.
pub const MPO_AHRS_FLAG_MAG_DISTURBED: u32 = 1 << 15;
/// A new magnetic field was accepted as the reference.
pub const MPO_AHRS_FLAG_MAG_NEW_FIELD: u32 = 1 << 16;
/// An IMU outage longer than `max_imu_gap`: the attitude restarted.
pub const MPO_AHRS_FLAG_IMU_GAP: u32 = 1 << 17;
/// The magnetometer disagreed with the GPS course and was not used.
pub const MPO_AHRS_FLAG_MAG_INCONSISTENT: u32 = 1 << 18;
/// A GPS fix was a glitch and was not used.
pub const MPO_AHRS_FLAG_GPS_REJECTED: u32 = 1 << 19;

const _: () = {
    let pairs = [
        (MPO_AHRS_FLAG_ACCEL_USED, flags::ACCEL_USED),
        (MPO_AHRS_FLAG_ACCEL_REJECTED, flags::ACCEL_REJECTED),
        (MPO_AHRS_FLAG_ACCEL_GATED, flags::ACCEL_GATED),
        (MPO_AHRS_FLAG_MAG_USED, flags::MAG_USED),
        (MPO_AHRS_FLAG_MAG_GATED, flags::MAG_GATED),
        (MPO_AHRS_FLAG_COURSE_USED, flags::COURSE_USED),
        (MPO_AHRS_FLAG_COURSE_GATED, flags::COURSE_GATED),
        (MPO_AHRS_FLAG_PITCH_SATURATED, flags::PITCH_SATURATED),
        (MPO_AHRS_FLAG_HEADING_UNINITIALISED, flags::HEADING_UNINITIALISED),
        (MPO_AHRS_FLAG_ACCEL_COMPENSATED, flags::ACCEL_COMPENSATED),
        (MPO_AHRS_FLAG_GAIN_FAILED, flags::GAIN_FAILED),
        (MPO_AHRS_FLAG_NOT_INITIALISED, flags::NOT_INITIALISED),
        (MPO_AHRS_FLAG_GPS_ACCEL_USED, flags::GPS_ACCEL_USED),
        (MPO_AHRS_FLAG_GPS_ACCEL_GATED, flags::GPS_ACCEL_GATED),
        (MPO_AHRS_FLAG_REST, flags::REST),
        (MPO_AHRS_FLAG_MAG_DISTURBED, flags::MAG_DISTURBED),
        (MPO_AHRS_FLAG_MAG_NEW_FIELD, flags::MAG_NEW_FIELD),
        (MPO_AHRS_FLAG_IMU_GAP, flags::IMU_GAP),
        (MPO_AHRS_FLAG_MAG_INCONSISTENT, flags::MAG_INCONSISTENT),
        (MPO_AHRS_FLAG_GPS_REJECTED, flags::GPS_REJECTED),
    ];
    let mut i = 0;
    while i < pairs.len() {
        assert!(pairs[i].0 == pairs[i].1, "a C flag differs from the core's");
        i += 1;
    }
};

/// The size in bytes of the library's real numbers (`MpoAhrsReal`): 8, or 4 for the library
/// built with the feature `f32`, whose header users define `MPO_AHRS_F32`. A program checks it
/// against `sizeof(MpoAhrsReal)` once: a mismatch would pass every number wrongly.
#[no_mangle]
pub extern "C" fn mpo_ahrs_real_size() -> usize {
    size_of::<Real>()
}

/// Size of `MpoAhrs` and `MpoAhrsState` in 8-byte words.
pub const MPO_AHRS_STORAGE_WORDS: usize = 1536;

/// An estimator, in storage the caller provides. Opaque: set up by `mpo_ahrs_init`. An MPO
/// (std build) keeps heap memory referenced from here: do not copy it, release it.
#[repr(C)]
pub struct MpoAhrs {
    _opaque: [u64; MPO_AHRS_STORAGE_WORDS],
}

/// The whole state of an estimator (`mpo_ahrs_get_state`), opaque. An EKF's or ESKF's is a plain
/// copy, which may be stored (in the same build of the library) and given back with
/// `mpo_ahrs_set_state`. An MPO's (std build) also holds its gain design on the heap: give it
/// back as often as needed, but do not copy its bytes, and free it with `mpo_ahrs_state_release`.
#[repr(C)]
pub struct MpoAhrsState {
    _opaque: [u64; MPO_AHRS_STORAGE_WORDS],
}

/// The settings of one estimator kind: the core's own settings structs, every setting the
/// Python and Rust faces have, with the core's documentation. Read the member of
/// `MpoAhrsSettings::kind` only. The MPOs' members are present in every build, so that one
/// header serves both (the library without `std` refuses their kinds).
#[repr(C)]
#[derive(Clone, Copy)]
pub union MpoAhrsKindSettings {
    /// `MPO_AHRS_EKF`.
    pub ekf: FilterSettings,
    /// `MPO_AHRS_ESKF`.
    pub eskf: EsSettings,
    /// `MPO_AHRS_MPO`: the EKF's settings as its weights (`filter`) and the gain design's.
    #[cfg(feature = "std")]
    pub mpo: MpoSettings,
    /// `MPO_AHRS_ESMPO`: the ESKF's settings as its weights (`filter`) and the gain design's.
    #[cfg(feature = "std")]
    pub esmpo: EsmpoSettings,
}

/// An estimator's settings. Fill it with `mpo_ahrs_settings_default` (kind and vehicle preset),
/// then change what differs (`mpo_ahrs_settings_aiding` and `mpo_ahrs_settings_noise` give the
/// parts every kind has).
#[repr(C)]
#[derive(Clone, Copy)]
pub struct MpoAhrsSettings {
    /// `MPO_AHRS_EKF`, `MPO_AHRS_ESKF`, `MPO_AHRS_MPO` or `MPO_AHRS_ESMPO`: which member of `of`.
    pub kind: u32,
    pub of: MpoAhrsKindSettings,
}

/// When an MPO recomputes its gain (`MpoAhrsMpoSettings::policy`): `tag` is
/// `MPO_AHRS_GAIN_EVERY_STEP`, `MPO_AHRS_GAIN_PERIODIC` (every `param` s) or
/// `MPO_AHRS_GAIN_ON_CHANGE` (relative tolerance `param`). The core's `GainPolicy` is an enum
/// with data, which cbindgen would spell with C11 anonymous unions: this is its C99 spelling
/// (`MpoAhrsGainPolicy` in C), under the core's name so that the settings that hold one refer to
/// it, and with the core's layout (checked in crates/ffi/src/lib.rs).
#[repr(C)]
#[derive(Clone, Copy)]
pub struct GainPolicy {
    pub tag: u32,
    pub param: Real,
}

/// `MpoAhrsGainPolicy::tag`: at every IMU sample (the paper).
pub const MPO_AHRS_GAIN_EVERY_STEP: u32 = 0;
/// `MpoAhrsGainPolicy::tag`: at most once per `param` s.
pub const MPO_AHRS_GAIN_PERIODIC: u32 = 1;
/// `MpoAhrsGainPolicy::tag`: when the model or the measurements changed by more than `param`.
pub const MPO_AHRS_GAIN_ON_CHANGE: u32 = 2;

#[cfg(feature = "std")]
const _: () = {
    use mpo_ahrs_core::observer::design::GainPolicy as Core;
    /// The tag of `p` and the parameter after it, read where C reads them.
    const fn tag(p: &Core) -> u32 {
        unsafe { *(p as *const Core).cast::<u32>() }
    }
    const fn param(p: &Core) -> Real {
        unsafe { *(p as *const Core).cast::<u8>().add(core::mem::offset_of!(GainPolicy, param)).cast::<Real>() }
    }
    assert!(size_of::<Core>() == size_of::<GainPolicy>() && align_of::<Core>() == align_of::<GainPolicy>());
    let (every, periodic, on_change) = (Core::EveryStep, Core::Periodic(0.25), Core::OnChange(0.5));
    assert!(
        tag(&every) == MPO_AHRS_GAIN_EVERY_STEP && tag(&periodic) == MPO_AHRS_GAIN_PERIODIC && tag(&on_change) == MPO_AHRS_GAIN_ON_CHANGE,
        "a gain policy tag differs from the core's"
    );
    assert!(param(&periodic) == 0.25 && param(&on_change) == 0.5, "the gain policy parameter is not where C reads it");
};

/// `MpoAhrsAidingSettings::body_velocity` as C may have written it: the core's values only.
const BODY_VELOCITY_VALUES: [u32; 2] = [BodyVelocity::Forward as u32, BodyVelocity::FromGps as u32];

/// Why the settings C wrote at `s` cannot be read as the core's: an enumeration holding a value
/// the core does not have (reading it as the core's type would be undefined behaviour).
///
/// # Safety
/// `s` points to `MpoAhrsSettings` whose `kind` is known to this build.
unsafe fn check_enums(s: *const MpoAhrsSettings) -> Result<(), &'static str> {
    let u = ptr::addr_of!((*s).of);
    let (aiding, policy): (*const AidingSettings, Option<*const GainPolicy>) = match (*s).kind {
        MPO_AHRS_EKF => (ptr::addr_of!((*u).ekf.aiding), None),
        MPO_AHRS_ESKF => (ptr::addr_of!((*u).eskf.aiding), None),
        #[cfg(feature = "std")]
        MPO_AHRS_MPO => (ptr::addr_of!((*u).mpo.filter.aiding), Some(ptr::addr_of!((*u).mpo.policy).cast())),
        #[cfg(feature = "std")]
        MPO_AHRS_ESMPO => (ptr::addr_of!((*u).esmpo.filter.aiding), Some(ptr::addr_of!((*u).esmpo.policy).cast())),
        _ => return Err("unknown estimator kind"),
    };
    if !BODY_VELOCITY_VALUES.contains(&ptr::read(ptr::addr_of!((*aiding).body_velocity).cast::<u32>())) {
        return Err("body_velocity must be MPO_AHRS_BODY_VELOCITY_FORWARD or MPO_AHRS_BODY_VELOCITY_FROM_GPS");
    }
    if let Some(p) = policy {
        if ptr::read(ptr::addr_of!((*p).tag)) > MPO_AHRS_GAIN_ON_CHANGE {
            return Err("policy.tag must be MPO_AHRS_GAIN_EVERY_STEP, _PERIODIC or _ON_CHANGE");
        }
    }
    Ok(())
}

/// The preset's settings of estimator `kind`, exactly those the Python estimators and the
/// command line take for that vehicle (the core's `Vehicle` presets).
fn preset_settings(kind: u32, v: Vehicle) -> Option<MpoAhrsKindSettings> {
    Some(match kind {
        MPO_AHRS_EKF => MpoAhrsKindSettings { ekf: v.filter(FilterSettings::default()) },
        MPO_AHRS_ESKF => MpoAhrsKindSettings { eskf: v.error_state(EsSettings::default()) },
        // Without a harmonic calibration: with one, the aircraft MPO weighs the heading less
        // (`heading_noise` of the preset; the Python `calibration_settings` sets it).
        #[cfg(feature = "std")]
        MPO_AHRS_MPO => MpoAhrsKindSettings { mpo: v.mpo(MpoSettings::default(), false) },
        #[cfg(feature = "std")]
        MPO_AHRS_ESMPO => MpoAhrsKindSettings { esmpo: v.esmpo(EsmpoSettings::default()) },
        _ => return None,
    })
}

/// The estimator itself.
enum Filter {
    Ekf(Ekf),
    Eskf(Eskf),
    #[cfg(feature = "std")]
    Mpo(Box<Mpo>),
    #[cfg(feature = "std")]
    Esmpo(Box<Esmpo>),
}

/// Runs `$body` with `$f` bound to the filter, whatever its kind.
macro_rules! with_filter {
    ($filter:expr, $f:ident => $body:expr) => {
        match $filter {
            Filter::Ekf($f) => $body,
            Filter::Eskf($f) => $body,
            #[cfg(feature = "std")]
            Filter::Mpo($f) => $body,
            #[cfg(feature = "std")]
            Filter::Esmpo($f) => $body,
        }
    };
}

/// The state of each kind: a plain copy for the Kalman filters, the MPOs' with their gain design
/// (matrices on the heap).
enum FilterState {
    Ekf(State<Ekf>),
    Eskf(State<Eskf>),
    #[cfg(feature = "std")]
    Mpo(Box<State<Mpo>>),
    #[cfg(feature = "std")]
    Esmpo(Box<State<Esmpo>>),
}

/// Time of the last sample of each stream, s (for the ordering checks).
#[derive(Clone, Copy)]
struct Clock {
    imu: Real,
    mag: Real,
    gps: Real,
}

const CLOCK_START: Clock = Clock { imu: Real::NEG_INFINITY, mag: Real::NEG_INFINITY, gps: Real::NEG_INFINITY };

const MESSAGE_LEN: usize = 200;
/// Marks a set-up `MpoAhrs`, a failed `mpo_ahrs_init` (message only) and a taken state.
const MAGIC: u64 = 0x6d70_6f61_6872_7331;
const MAGIC_FAILED: u64 = 0x6d70_6f61_6872_7330;
const MAGIC_STATE: u64 = 0x6d70_6f61_6872_7353;

/// What an `MpoAhrs` holds. `magic` and `message` come first so that a failed set-up (which
/// writes nothing else) can still be asked why.
#[repr(C)]
struct Handle {
    magic: u64,
    message: [u8; MESSAGE_LEN],
    clock: Clock,
    filter: Filter,
}

#[repr(C)]
struct StateInner {
    magic: u64,
    clock: Clock,
    state: FilterState,
}

const _: () = {
    assert!(size_of::<Handle>() <= size_of::<MpoAhrs>(), "MPO_AHRS_STORAGE_WORDS too small for the estimator");
    assert!(size_of::<StateInner>() <= size_of::<MpoAhrsState>(), "MPO_AHRS_STORAGE_WORDS too small for the state");
    assert!(align_of::<Handle>() <= align_of::<MpoAhrs>() && align_of::<StateInner>() <= align_of::<MpoAhrsState>());
};

/// A message into a fixed buffer, cut to fit, NUL-terminated.
struct Message<'a> {
    buf: &'a mut [u8; MESSAGE_LEN],
    len: usize,
}

impl Write for Message<'_> {
    fn write_str(&mut self, s: &str) -> core::fmt::Result {
        let room = MESSAGE_LEN - 1 - self.len;
        let n = s.len().min(room);
        self.buf[self.len..self.len + n].copy_from_slice(&s.as_bytes()[..n]);
        self.len += n;
        self.buf[self.len] = 0;
        Ok(())
    }
}

fn set_message(buf: &mut [u8; MESSAGE_LEN], args: core::fmt::Arguments<'_>) {
    buf[0] = 0;
    let _ = Message { buf, len: 0 }.write_fmt(args);
}

/// The set-up estimator behind `p`.
///
/// # Safety
/// `p` is NULL or points to an `MpoAhrs`.
unsafe fn handle<'a>(p: *mut MpoAhrs) -> Result<&'a mut Handle, i32> {
    if p.is_null() {
        return Err(MPO_AHRS_ERR_NULL);
    }
    let h = p.cast::<Handle>();
    if ptr::read(p.cast::<u64>()) != MAGIC {
        return Err(MPO_AHRS_ERR_UNINITIALISED);
    }
    Ok(&mut *h)
}

fn status(r: Result<(), i32>) -> i32 {
    r.err().unwrap_or(MPO_AHRS_OK)
}

/// The vehicle preset of a C string.
///
/// # Safety
/// `name` is NULL or a NUL-terminated string.
unsafe fn vehicle(name: *const c_char) -> Result<Vehicle, i32> {
    if name.is_null() {
        return Err(MPO_AHRS_ERR_NULL);
    }
    CStr::from_ptr(name).to_str().ok().and_then(Vehicle::from_name).ok_or(MPO_AHRS_ERR_PRESET)
}

/// Fills `out` with the core's settings of estimator `kind` for the vehicle `preset`
/// (`"car"`, `"aircraft"`, `"unknown"`, ...: `mpo_ahrs_preset_name`).
///
/// # Safety
/// `out` points to writable `MpoAhrsSettings`; `preset` is a NUL-terminated string.
#[no_mangle]
pub unsafe extern "C" fn mpo_ahrs_settings_default(out: *mut MpoAhrsSettings, kind: u32, preset: *const c_char) -> i32 {
    status((|| {
        if out.is_null() {
            return Err(MPO_AHRS_ERR_NULL);
        }
        let v = vehicle(preset)?;
        let of = preset_settings(kind, v).ok_or(MPO_AHRS_ERR_KIND)?;
        ptr::write(out, MpoAhrsSettings { kind, of });
        Ok(())
    })())
}

/// The name of vehicle preset `index` (0, 1, ...) copied into `buf` (`len` bytes, NUL
/// included); returns the name's length, 0 past the last preset.
///
/// # Safety
/// `buf` points to `len` writable bytes (or `len` is 0).
#[no_mangle]
pub unsafe extern "C" fn mpo_ahrs_preset_name(index: usize, buf: *mut c_char, len: usize) -> usize {
    let Some((name, _)) = Vehicle::ALL.get(index) else { return 0 };
    if !buf.is_null() && len > 0 {
        let n = name.len().min(len - 1);
        ptr::copy_nonoverlapping(name.as_ptr().cast::<c_char>(), buf, n);
        *buf.add(n) = 0;
    }
    name.len()
}

/// The aiding settings of `s` (its kind's member; NULL for a kind unknown to this build): the
/// part every kind has (gravity, declination, magnetometer and GPS use, ...).
///
/// # Safety
/// `s` is NULL or points to `MpoAhrsSettings`.
#[no_mangle]
pub unsafe extern "C" fn mpo_ahrs_settings_aiding(s: *mut MpoAhrsSettings) -> *mut AidingSettings {
    parts(s).map_or(ptr::null_mut(), |p| p.0)
}

/// The noise settings of `s` (its kind's member; NULL for a kind unknown to this build): the
/// part every kind has.
///
/// # Safety
/// `s` is NULL or points to `MpoAhrsSettings`.
#[no_mangle]
pub unsafe extern "C" fn mpo_ahrs_settings_noise(s: *mut MpoAhrsSettings) -> *mut NoiseSettings {
    parts(s).map_or(ptr::null_mut(), |p| p.1)
}

/// Where the aiding and noise settings of `s`'s kind are (no value is read but the kind).
///
/// # Safety
/// `s` is NULL or points to `MpoAhrsSettings`.
unsafe fn parts(s: *mut MpoAhrsSettings) -> Option<(*mut AidingSettings, *mut NoiseSettings)> {
    if s.is_null() {
        return None;
    }
    let u = ptr::addr_of_mut!((*s).of);
    Some(match ptr::read(ptr::addr_of!((*s).kind)) {
        MPO_AHRS_EKF => (ptr::addr_of_mut!((*u).ekf.aiding), ptr::addr_of_mut!((*u).ekf.noise)),
        MPO_AHRS_ESKF => (ptr::addr_of_mut!((*u).eskf.aiding), ptr::addr_of_mut!((*u).eskf.noise)),
        #[cfg(feature = "std")]
        MPO_AHRS_MPO => (ptr::addr_of_mut!((*u).mpo.filter.aiding), ptr::addr_of_mut!((*u).mpo.filter.noise)),
        #[cfg(feature = "std")]
        MPO_AHRS_ESMPO => (ptr::addr_of_mut!((*u).esmpo.filter.aiding), ptr::addr_of_mut!((*u).esmpo.filter.noise)),
        _ => return None,
    })
}

/// Sets up an estimator in `ahrs` with `settings`. On `MPO_AHRS_ERR_SETTINGS`,
/// `mpo_ahrs_last_error(ahrs)` names the setting. An `ahrs` set up before is released first.
///
/// # Safety
/// `ahrs` points to writable `MpoAhrs` storage, `settings` to `MpoAhrsSettings`.
#[no_mangle]
pub unsafe extern "C" fn mpo_ahrs_init(ahrs: *mut MpoAhrs, settings: *const MpoAhrsSettings) -> i32 {
    if ahrs.is_null() || settings.is_null() {
        return MPO_AHRS_ERR_NULL;
    }
    mpo_ahrs_release(ahrs);
    let h = ahrs.cast::<Handle>();
    ptr::write(ptr::addr_of_mut!((*h).magic), MAGIC_FAILED);
    let message = &mut *ptr::addr_of_mut!((*h).message);
    let kind = ptr::read(ptr::addr_of!((*settings).kind));
    if preset_settings(kind, Vehicle::Unknown).is_none() {
        set_message(message, format_args!("unknown estimator kind {kind} (or not in this build)"));
        return MPO_AHRS_ERR_KIND;
    }
    if let Err(e) = check_enums(settings) {
        set_message(message, format_args!("invalid settings: {e}"));
        return MPO_AHRS_ERR_SETTINGS;
    }
    // The kind is known and its enumerations hold the core's values: its member is the core's
    // settings struct.
    let of = ptr::read(ptr::addr_of!((*settings).of));
    let filter = match kind {
        MPO_AHRS_EKF => Ekf::new(of.ekf).map(Filter::Ekf),
        MPO_AHRS_ESKF => Eskf::new(of.eskf).map(Filter::Eskf),
        #[cfg(feature = "std")]
        MPO_AHRS_MPO => Mpo::new(of.mpo).map(|f| Filter::Mpo(Box::new(f))),
        #[cfg(feature = "std")]
        MPO_AHRS_ESMPO => Esmpo::new(of.esmpo).map(|f| Filter::Esmpo(Box::new(f))),
        _ => unreachable!("kinds checked above"),
    };
    match filter {
        Ok(f) => {
            ptr::write(ptr::addr_of_mut!((*h).filter), f);
            ptr::write(ptr::addr_of_mut!((*h).clock), CLOCK_START);
            message[0] = 0;
            ptr::write(ptr::addr_of_mut!((*h).magic), MAGIC);
            MPO_AHRS_OK
        }
        Err(e) => {
            set_message(message, format_args!("invalid settings: {e}"));
            MPO_AHRS_ERR_SETTINGS
        }
    }
}

/// Releases what `ahrs` holds (an MPO's heap memory; nothing else); the storage may then be
/// reused or freed. Harmless on storage that is not set up.
///
/// # Safety
/// `ahrs` is NULL or points to `MpoAhrs` storage.
#[no_mangle]
pub unsafe extern "C" fn mpo_ahrs_release(ahrs: *mut MpoAhrs) {
    if let Ok(h) = handle(ahrs) {
        h.magic = 0;
        ptr::drop_in_place(ptr::addr_of_mut!(h.filter));
    }
}

/// Why the last call on `ahrs` failed, in words (empty after a success of `mpo_ahrs_init`).
///
/// # Safety
/// `ahrs` is NULL or points to `MpoAhrs` storage.
#[no_mangle]
pub unsafe extern "C" fn mpo_ahrs_last_error(ahrs: *const MpoAhrs) -> *const c_char {
    const NOT_SET_UP: &CStr = c"the MpoAhrs was not set up by mpo_ahrs_init";
    if ahrs.is_null() {
        return c"NULL MpoAhrs".as_ptr();
    }
    let magic = ptr::read(ahrs.cast::<u64>());
    if magic != MAGIC && magic != MAGIC_FAILED {
        return NOT_SET_UP.as_ptr();
    }
    ptr::addr_of!((*ahrs.cast::<Handle>()).message).cast::<c_char>()
}

/// Checks a sample's time against the stream's last and its values for finiteness.
fn check_sample(msg: &mut [u8; MESSAGE_LEN], stream: &str, t: Real, last: &mut Real, values: &[&[Real; 3]]) -> Result<(), i32> {
    if !t.is_finite() || t <= *last {
        set_message(msg, format_args!("{stream}: time {t} s does not increase (previous {} s); sample not used", *last));
        return Err(MPO_AHRS_ERR_INPUT);
    }
    if let Some(v) = values.iter().find(|v| v.iter().any(|x| !x.is_finite())) {
        set_message(msg, format_args!("{stream} at {t} s: a value is not finite ({v:?}); sample not used"));
        return Err(MPO_AHRS_ERR_INPUT);
    }
    *last = t;
    Ok(())
}

/// # Safety
/// `p` is NULL or points to 3 reals (`MpoAhrsReal`).
unsafe fn vec3<'a>(p: *const Real) -> Result<&'a [Real; 3], i32> {
    if p.is_null() {
        return Err(MPO_AHRS_ERR_NULL);
    }
    Ok(&*p.cast::<[Real; 3]>())
}

/// One IMU sample at time `t` (s): `gyro` (rad/s, the mean rate over the interval ending at `t`)
/// and `accel` (specific force, m/s^2), body frame.
///
/// # Safety
/// `ahrs` points to a set-up `MpoAhrs`; `gyro` and `accel` to 3 reals (`MpoAhrsReal`) each.
#[no_mangle]
pub unsafe extern "C" fn mpo_ahrs_update_imu(ahrs: *mut MpoAhrs, t: Real, gyro: *const Real, accel: *const Real) -> i32 {
    status((|| {
        let h = handle(ahrs)?;
        let (g, a) = (vec3(gyro)?, vec3(accel)?);
        check_sample(&mut h.message, "imu", t, &mut h.clock.imu, &[g, a])?;
        let (g, a) = (Vector3::from(*g), Vector3::from(*a));
        with_filter!(&mut h.filter, f => f.update_imu(t, &g, &a));
        Ok(())
    })())
}

/// As `mpo_ahrs_update_imu`, the sample `dt` seconds after the previous one (the first at `dt`).
///
/// # Safety
/// As `mpo_ahrs_update_imu`.
#[no_mangle]
pub unsafe extern "C" fn mpo_ahrs_update_imu_dt(ahrs: *mut MpoAhrs, dt: Real, gyro: *const Real, accel: *const Real) -> i32 {
    let last = match handle(ahrs) {
        Ok(h) => h.clock.imu,
        Err(e) => return e,
    };
    mpo_ahrs_update_imu(ahrs, if last.is_finite() { last + dt } else { dt }, gyro, accel)
}

/// One magnetometer sample at `t` (s), body frame, any consistent unit (uT).
///
/// # Safety
/// `ahrs` points to a set-up `MpoAhrs`; `mag` to 3 reals (`MpoAhrsReal`).
#[no_mangle]
pub unsafe extern "C" fn mpo_ahrs_update_mag(ahrs: *mut MpoAhrs, t: Real, mag: *const Real) -> i32 {
    status((|| {
        let h = handle(ahrs)?;
        let m = vec3(mag)?;
        check_sample(&mut h.message, "mag", t, &mut h.clock.mag, &[m])?;
        let m = Vector3::from(*m);
        with_filter!(&mut h.filter, f => f.update_mag(t, &m));
        Ok(())
    })())
}

/// One GPS fix at `t` (s): `lla` latitude (deg), longitude (deg), altitude (m); `vel_ned` (m/s).
///
/// # Safety
/// `ahrs` points to a set-up `MpoAhrs`; `lla` and `vel_ned` to 3 reals (`MpoAhrsReal`) each.
#[no_mangle]
pub unsafe extern "C" fn mpo_ahrs_update_gps(ahrs: *mut MpoAhrs, t: Real, lla: *const Real, vel_ned: *const Real) -> i32 {
    status((|| {
        let h = handle(ahrs)?;
        let (p, v) = (vec3(lla)?, vec3(vel_ned)?);
        check_sample(&mut h.message, "gps", t, &mut h.clock.gps, &[p, v])?;
        let (p, v) = (Vector3::from(*p), Vector3::from(*v));
        with_filter!(&mut h.filter, f => f.update_gps(t, &p, &v));
        Ok(())
    })())
}

/// The current estimate into `out`, with the flags gathered since the previous call (which
/// this call clears): read it once after each IMU sample and the samples at its time.
///
/// # Safety
/// `ahrs` points to a set-up `MpoAhrs`; `out` to writable `MpoAhrsOutput` (the core's `Output`).
#[no_mangle]
pub unsafe extern "C" fn mpo_ahrs_output(ahrs: *mut MpoAhrs, out: *mut Output) -> i32 {
    status((|| {
        let h = handle(ahrs)?;
        if out.is_null() {
            return Err(MPO_AHRS_ERR_NULL);
        }
        ptr::write(out, with_filter!(&mut h.filter, f => f.take_output()));
        Ok(())
    })())
}

/// Back to the un-started state of a new estimator with the same settings (the sample times
/// start afresh too).
///
/// # Safety
/// `ahrs` points to a set-up `MpoAhrs`.
#[no_mangle]
pub unsafe extern "C" fn mpo_ahrs_reset(ahrs: *mut MpoAhrs) -> i32 {
    status((|| {
        let h = handle(ahrs)?;
        with_filter!(&mut h.filter, f => f.reset());
        h.clock = CLOCK_START;
        Ok(())
    })())
}

/// Sets the heading (yaw, rad, NED) outright, keeping roll, pitch and the gyroscope bias, with
/// the uncertainty `init_heading_sigma`; later magnetometer or course samples correct it.
/// `MPO_AHRS_ERR_NOT_STARTED` before the first levelled accelerometer sample.
///
/// # Safety
/// `ahrs` points to a set-up `MpoAhrs`.
#[no_mangle]
pub unsafe extern "C" fn mpo_ahrs_set_heading(ahrs: *mut MpoAhrs, yaw: Real) -> i32 {
    status((|| {
        let h = handle(ahrs)?;
        if !yaw.is_finite() {
            set_message(&mut h.message, format_args!("set_heading: the heading {yaw} is not finite"));
            return Err(MPO_AHRS_ERR_INPUT);
        }
        let started = with_filter!(&h.filter, f => f.started());
        if !started {
            set_message(&mut h.message, format_args!("set_heading: the estimator has not started (no accelerometer sample levelled yet)"));
            return Err(MPO_AHRS_ERR_NOT_STARTED);
        }
        let r = with_filter!(&mut h.filter, f => f.set_yaw(yaw));
        r.map_err(|e| {
            set_message(&mut h.message, format_args!("set_heading: {e}"));
            MPO_AHRS_ERR_INPUT
        })
    })())
}

/// Copies the whole state of `ahrs` into `state` (released first if it holds an MPO's state
/// taken before).
///
/// # Safety
/// `ahrs` points to a set-up `MpoAhrs`; `state` to writable `MpoAhrsState`.
#[no_mangle]
pub unsafe extern "C" fn mpo_ahrs_get_state(ahrs: *mut MpoAhrs, state: *mut MpoAhrsState) -> i32 {
    status((|| {
        let h = handle(ahrs)?;
        if state.is_null() {
            return Err(MPO_AHRS_ERR_NULL);
        }
        let st = match &h.filter {
            Filter::Ekf(f) => FilterState::Ekf(f.state()),
            Filter::Eskf(f) => FilterState::Eskf(f.state()),
            #[cfg(feature = "std")]
            Filter::Mpo(f) => FilterState::Mpo(Box::new(f.state())),
            #[cfg(feature = "std")]
            Filter::Esmpo(f) => FilterState::Esmpo(Box::new(f.state())),
        };
        mpo_ahrs_state_release(state);
        ptr::write(state.cast::<StateInner>(), StateInner { magic: MAGIC_STATE, clock: h.clock, state: st });
        Ok(())
    })())
}

/// Restores a state taken by `mpo_ahrs_get_state` from an estimator of the same kind and
/// settings: given the same samples, `ahrs` then gives exactly that estimator's output. The state
/// stays valid (it may be given back again).
///
/// # Safety
/// `ahrs` points to a set-up `MpoAhrs`; `state` to `MpoAhrsState` filled by `mpo_ahrs_get_state`.
#[no_mangle]
pub unsafe extern "C" fn mpo_ahrs_set_state(ahrs: *mut MpoAhrs, state: *const MpoAhrsState) -> i32 {
    status((|| {
        let h = handle(ahrs)?;
        if state.is_null() {
            return Err(MPO_AHRS_ERR_NULL);
        }
        if ptr::read(state.cast::<u64>()) != MAGIC_STATE {
            set_message(&mut h.message, format_args!("set_state: not a state taken by mpo_ahrs_get_state"));
            return Err(MPO_AHRS_ERR_STATE);
        }
        let st = &*state.cast::<StateInner>();
        let r = match (&mut h.filter, &st.state) {
            (Filter::Ekf(f), FilterState::Ekf(s)) => f.set_state(s),
            (Filter::Eskf(f), FilterState::Eskf(s)) => f.set_state(s),
            #[cfg(feature = "std")]
            (Filter::Mpo(f), FilterState::Mpo(s)) => f.set_state(s),
            #[cfg(feature = "std")]
            (Filter::Esmpo(f), FilterState::Esmpo(s)) => f.set_state(s),
            _ => Err("the state is of another estimator kind"),
        };
        r.map_err(|e| {
            set_message(&mut h.message, format_args!("set_state: {e}"));
            MPO_AHRS_ERR_STATE
        })?;
        h.clock = st.clock;
        Ok(())
    })())
}

/// Frees what a state holds (an MPO's gain design; nothing otherwise); the state is then no
/// longer one. Harmless on storage that holds no state.
///
/// # Safety
/// `state` is NULL or points to `MpoAhrsState` storage.
#[no_mangle]
pub unsafe extern "C" fn mpo_ahrs_state_release(state: *mut MpoAhrsState) {
    if !state.is_null() && ptr::read(state.cast::<u64>()) == MAGIC_STATE {
        let st = state.cast::<StateInner>();
        ptr::write(ptr::addr_of_mut!((*st).magic), 0);
        ptr::drop_in_place(ptr::addr_of_mut!((*st).state));
    }
}

/// Without std there is no unwinding: a panic (an invariant broken inside the library, which
/// the tests do not reach) stops here, where a watchdog or debugger finds it.
#[cfg(not(feature = "std"))]
#[panic_handler]
fn panic(_: &core::panic::PanicInfo<'_>) -> ! {
    loop {}
}
