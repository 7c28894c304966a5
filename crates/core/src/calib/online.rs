//! Online calibration of a vehicle's magnetometer against a reference heading (the GPS course of
//! a car), sample by sample without allocation: the level field model first, which holds for a
//! hard iron of any size, then the paper's harmonic deviation of its heading (soft iron).

use crate::math::real::Real;
use nalgebra::SVector;

use super::harmonic::{sector_of, Excitation, HarmonicRls, RlsConfig, N_SECTORS};
use super::lsq::SqrtInfo;
use crate::math::fmath::{atan2, cos, fabs, sin, sqrt};
use crate::math::rotation::wrap_pi;

/// The level ("centred") field model learned against the course: in the levelled body frame
/// the horizontal field is the earth's horizontal field `(X, Y)` (NED) seen at the heading `ψ`
/// plus a constant offset `b` (the horizontal hard iron of the vehicle):
/// `h_x = X cos ψ + Y sin ψ + b_x`, `h_y = −X sin ψ + Y cos ψ + b_y`. Linear in `(X, Y, b_x, b_y)`,
/// and valid for a hard iron of any size (the harmonic model in the measured heading breaks down
/// once the offset approaches the horizontal field, where the measured heading stops covering the
/// circle).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct LevelField {
    /// Earth's horizontal field, north and east, in the magnetometer's unit.
    pub field: [Real; 2],
    /// Offset in the levelled body frame, forward and right, in the magnetometer's unit.
    pub offset: [Real; 2],
}

impl LevelField {
    /// True heading (rad) of the levelled field `(hx, hy)`, `None` when what is left after the
    /// offset is too small to point anywhere.
    pub fn heading(&self, hx: Real, hy: Real) -> Option<Real> {
        let (u, v) = (hx - self.offset[0], hy - self.offset[1]);
        let h2 = self.field[0] * self.field[0] + self.field[1] * self.field[1];
        (u * u + v * v > MIN_FIELD_FRACTION * MIN_FIELD_FRACTION * h2)
            .then(|| wrap_pi(atan2(self.field[1], self.field[0]) + atan2(-v, u)))
    }
}

/// Below this fraction of the learned horizontal field a corrected sample has no heading.
const MIN_FIELD_FRACTION: Real = 0.2;

/// The level model is published only when its horizontal field is at least this many times the
/// RMS scatter of the samples about it: a field of the size of the scatter leaves each sample's
/// heading tens of degrees off, however well determined the fit is. Field anomalies along a road
/// as strong as the horizontal field keep it unpublished, rightly.
pub const MIN_FIELD_TO_SCATTER: Real = 3.0;

/// Online calibration of a vehicle's magnetometer against a reference heading (the GPS course): the level field model, then the harmonic deviation of
/// its heading (soft iron), each published only once the headings driven determine it.
#[derive(Clone, Copy, Debug)]
pub struct OnlineCalibration {
    level: SqrtInfo<4>,
    sectors: [Real; N_SECTORS],
    excitation: Excitation,
    level_fit: Option<LevelField>,
    harmonic: HarmonicRls,
    fixes: u64,
    last_psi: Option<Real>,
    turned: Real,
    field_to_scatter: Option<Real>,
}

/// How far the online calibration has come.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Stage {
    /// Collecting headings: no model published yet.
    Collecting,
    /// The level field model is published (hard iron and the field's direction).
    Level,
    /// The harmonic deviation of the level model's heading is published too (soft iron).
    Harmonic,
}

impl Stage {
    pub fn name(self) -> &'static str {
        match self {
            Stage::Collecting => "collecting",
            Stage::Level => "level",
            Stage::Harmonic => "harmonic",
        }
    }
}

/// What the online calibration has seen and learned.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct OnlineState {
    pub stage: Stage,
    /// Course fixes learned from.
    pub fixes: u64,
    /// Headings turned through while learning, in full turns.
    pub turns: Real,
    /// Excitation of the level model's data (sectors of the course occupied, with forgetting).
    pub excitation: Excitation,
    pub level_field: Option<LevelField>,
    /// The harmonic coefficients `[A, B, C, D, E]` (rad), once published.
    pub harmonic: Option<[Real; 5]>,
    /// The latest level fit's horizontal field over the RMS scatter of the samples about it, once
    /// the headings driven determine a fit: published from [`MIN_FIELD_TO_SCATTER`] on.
    pub field_to_scatter: Option<Real>,
}

impl OnlineCalibration {
    /// New, empty; `None` only if the default recursive-fit settings were refused.
    pub fn new() -> Option<Self> {
        let harmonic = HarmonicRls::new(RlsConfig::default()).ok()?;
        let excitation = Excitation::from_parts(&[0.0; N_SECTORS], 1.0, Real::INFINITY);
        Some(Self {
            level: SqrtInfo::new(),
            sectors: [0.0; N_SECTORS],
            excitation,
            level_fit: None,
            harmonic,
            fixes: 0,
            last_psi: None,
            turned: 0.0,
            field_to_scatter: None,
        })
    }

    /// One pair of levelled field and true heading `psi` (the course at the sample's time).
    pub fn update(&mut self, hx: Real, hy: Real, psi: Real) {
        let lambda = self.harmonic.config().lambda;
        let limits = self.harmonic.config().limits;
        let (s, c) = (sin(psi), cos(psi));
        self.level.forget(lambda);
        self.level.add(&SVector::from([c, s, 1.0, 0.0]), hx);
        self.level.add(&SVector::from([-s, c, 0.0, 1.0]), hy);
        self.sectors.iter_mut().for_each(|w| *w *= lambda);
        self.sectors[sector_of(psi)] += 1.0;
        self.fixes += 1;
        self.turned += self.last_psi.map_or(0.0, |last| fabs(wrap_pi(psi - last)));
        self.last_psi = Some(psi);
        let excitation = Excitation::from_parts(&self.sectors, limits.min_sector_weight, self.level.cond_normalised());
        self.excitation = excitation;
        if excitation.passes(&limits) {
            if let Some(x) = self.level.solve(self.harmonic.config().ridge) {
                let fit = LevelField { field: [x[0], x[1]], offset: [x[2], x[3]] };
                // A field no larger than the scatter about the fit is not a field.
                let rms = sqrt(self.level.rss.max(0.0) / self.level.weight.max(1.0));
                let field = sqrt(fit.field[0] * fit.field[0] + fit.field[1] * fit.field[1]);
                self.field_to_scatter = Some(if rms > 0.0 { field / rms } else { Real::INFINITY });
                if field > MIN_FIELD_TO_SCATTER * rms {
                    self.level_fit = Some(fit);
                }
            }
        }
        if let Some(psi_level) = self.level_fit.and_then(|f| f.heading(hx, hy)) {
            self.harmonic.update(psi_level, psi);
        }
    }

    /// Learned true heading of a levelled field, `None` before the level model is published.
    pub fn heading(&self, hx: Real, hy: Real) -> Option<Real> {
        let psi = self.level_fit?.heading(hx, hy)?;
        Some(wrap_pi(self.harmonic.apply(psi).unwrap_or(psi)))
    }

    /// The level field model, once published.
    pub fn level_field(&self) -> Option<LevelField> {
        self.level_fit
    }

    /// What it has seen and learned so far.
    pub fn state(&self) -> OnlineState {
        let harmonic = self.harmonic.coefficients();
        let stage = match (self.level_fit, harmonic) {
            (None, _) => Stage::Collecting,
            (Some(_), None) => Stage::Level,
            (Some(_), Some(_)) => Stage::Harmonic,
        };
        OnlineState {
            stage,
            fixes: self.fixes,
            turns: self.turned / (2.0 * crate::math::real::consts::PI),
            excitation: self.excitation,
            level_field: self.level_fit,
            harmonic,
            field_to_scatter: self.field_to_scatter,
        }
    }

    /// The harmonic stage (of the level model's heading).
    pub fn harmonic(&self) -> &HarmonicRls {
        &self.harmonic
    }
}
