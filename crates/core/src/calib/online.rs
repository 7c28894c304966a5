//! Online calibration of a vehicle's magnetometer against a reference heading (the GPS course of
//! a car), sample by sample without allocation: the level field model first, which holds for a
//! hard iron of any size, then the paper's harmonic deviation of its heading (soft iron).

use nalgebra::SVector;

use super::harmonic::{sector_of, Excitation, HarmonicRls, RlsConfig, N_SECTORS};
use super::lsq::SqrtInfo;
use crate::math::fmath::{atan2, cos, sin, sqrt};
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
    pub field: [f64; 2],
    /// Offset in the levelled body frame, forward and right, in the magnetometer's unit.
    pub offset: [f64; 2],
}

impl LevelField {
    /// True heading (rad) of the levelled field `(hx, hy)`, `None` when what is left after the
    /// offset is too small to point anywhere.
    pub fn heading(&self, hx: f64, hy: f64) -> Option<f64> {
        let (u, v) = (hx - self.offset[0], hy - self.offset[1]);
        let h2 = self.field[0] * self.field[0] + self.field[1] * self.field[1];
        (u * u + v * v > MIN_FIELD_FRACTION * MIN_FIELD_FRACTION * h2)
            .then(|| wrap_pi(atan2(self.field[1], self.field[0]) + atan2(-v, u)))
    }
}

/// Below this fraction of the learned horizontal field a corrected sample has no heading.
const MIN_FIELD_FRACTION: f64 = 0.2;

/// Online calibration of a vehicle's magnetometer against a reference heading (the GPS course): the level field model, then the harmonic deviation of
/// its heading (soft iron), each published only once the headings driven determine it.
#[derive(Clone, Copy, Debug)]
pub struct OnlineCalibration {
    level: SqrtInfo<4>,
    sectors: [f64; N_SECTORS],
    level_fit: Option<LevelField>,
    harmonic: HarmonicRls,
}

impl OnlineCalibration {
    /// New, empty; `None` only if the default recursive-fit settings were refused.
    pub fn new() -> Option<Self> {
        let harmonic = HarmonicRls::new(RlsConfig::default()).ok()?;
        Some(Self { level: SqrtInfo::new(), sectors: [0.0; N_SECTORS], level_fit: None, harmonic })
    }

    /// One pair of levelled field and true heading `psi` (the course at the sample's time).
    pub fn update(&mut self, hx: f64, hy: f64, psi: f64) {
        let lambda = self.harmonic.config().lambda;
        let limits = self.harmonic.config().limits;
        let (s, c) = (sin(psi), cos(psi));
        self.level.forget(lambda);
        self.level.add(&SVector::from([c, s, 1.0, 0.0]), hx);
        self.level.add(&SVector::from([-s, c, 0.0, 1.0]), hy);
        self.sectors.iter_mut().for_each(|w| *w *= lambda);
        self.sectors[sector_of(psi)] += 1.0;
        let excitation = Excitation::from_parts(&self.sectors, limits.min_sector_weight, self.level.cond_normalised());
        if excitation.passes(&limits) {
            if let Some(x) = self.level.solve(self.harmonic.config().ridge) {
                let fit = LevelField { field: [x[0], x[1]], offset: [x[2], x[3]] };
                // A field no larger than the scatter about the fit is not a field.
                let rms = sqrt(self.level.rss.max(0.0) / self.level.weight.max(1.0));
                if fit.field[0] * fit.field[0] + fit.field[1] * fit.field[1] > 9.0 * rms * rms {
                    self.level_fit = Some(fit);
                }
            }
        }
        if let Some(psi_level) = self.level_fit.and_then(|f| f.heading(hx, hy)) {
            self.harmonic.update(psi_level, psi);
        }
    }

    /// Learned true heading of a levelled field, `None` before the level model is published.
    pub fn heading(&self, hx: f64, hy: f64) -> Option<f64> {
        let psi = self.level_fit?.heading(hx, hy)?;
        Some(wrap_pi(self.harmonic.apply(psi).unwrap_or(psi)))
    }

    /// The level field model, once published.
    pub fn level_field(&self) -> Option<LevelField> {
        self.level_fit
    }

    /// The harmonic stage (of the level model's heading).
    pub fn harmonic(&self) -> &HarmonicRls {
        &self.harmonic
    }
}
