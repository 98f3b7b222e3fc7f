//! The packing constants that make a settled stack's surface sit at the heightfield's height.
//!
//! Measured with the CPU stepper (sand preset: friction 0.55, rolling resistance 0.05,
//! restitution 0.45, docs/dem-model.md) by `tests/convert_calibrate.rs` (ignored tests that
//! print the numbers). Flat patches of two depths are stacked, settled, rendered top-down and
//! sampled like [`super::to_heightfield`] does. The rendered surface above the bedrock, `H`,
//! is linear in the granules per unit area `n / a^2`:
//! `H = volume_per_granule * n / a^2 + surface_offset`; the two runs give both constants.
//!
//! With the settling drag ([`Calibration::default`], [`SETTLING_DRAG`]: 2 / t0 for 50 frames,
//! released over 10):
//! - `volume_per_granule` 3.236 d^3: `cargo test -p granterra-core --test convert_calibrate
//!   -- --ignored --nocapture measure_packing` (4 and 8 diameters deep, 40 x 40 diameter
//!   patch, 0.25 m particles; the 200-frame line, where the 4 d bed rests: 3.2363 d^3 and
//!   0.392 d; 3.2405 / 0.388 at 100 frames).
//! - `surface_offset` 0.437 d: the measured 0.392 d plus the flat round trip's mean excess with
//!   it (+0.044 / +0.046 d, seeds 0 / 1: `GRANTERRA_TERRAINS=flat GRANTERRA_SETTLING=2,50,10
//!   GRANTERRA_CONSTANTS=3.236,0.392,0.37 ... measure_settling`); the test patch is smaller
//!   than the measuring one and its edge packs differently.
//! - `slope_offset` 0.25: zeroes the 20- and 30-degree means once the surface offset is raised
//!   (with 0.37 they were -0.000 / -0.015 d at 20 degrees and -0.012 / -0.011 d at 30, seeds
//!   0 / 1, before the surface offset took its 0.045 d).
//! - Round trips (tests/convert_roundtrip.rs, seed 0, 100 frames; RMS d / volume): flat
//!   0.037 / -0.58%, 20 degrees 0.056 / -0.59%, 30 degrees 0.087 / +0.23%, rough
//!   0.070 / -0.64%.
//!
//! Without the drag ([`Calibration::undamped`], the paper's plain settling):
//! `GRANTERRA_UNDAMPED=1 ... measure_packing` gives 3.268 d^3 and 0.272 d (200 frames); the
//! slope offset stays 0.40. Round trips (seed 0): flat 0.038 d / +0.07%, 20 degrees
//! 0.085 d / -0.13%, rough 0.087 d / -0.13%; 30 degrees 0.160 d / +0.08%: the steep bed
//! reshapes while it packs, so the drag stays the default.
//!
//! In the position-based model ([`Calibration::position_based`], the same drag; the scene's
//! `[material] model = "pbd"` selects it, [`Calibration::for_model`]):
//! `GRANTERRA_MODEL=pbd ... measure_packing` gives 3.195 d^3 and 0.572 d (200 frames; 3.193
//! and 0.579 at 100); the surface offset 0.534 d takes off the flat round trip's mean excess
//! with it (-0.038 d, seed 0); the slope offset 0.35 zeroes the slopes' means (with it
//! -0.013 / -0.020 d at 20 / 30 degrees, seed 0; -0.024 / -0.015, seed 1). Round trips
//! (tests/convert_roundtrip_pbd.rs, seed 0, 100 frames; RMS d / volume): flat 0.048 / -0.91%,
//! 20 degrees 0.047 / -0.52%, 30 degrees 0.058 / -0.73%, rough 0.066 / -0.32%; seed 1: 0.050 /
//! -1.00%, 0.054 / -0.83%, 0.056 / -0.56%, 0.060 / -0.47%.
//!
//! The edge (`edge_lift`): the bed hangs a little on the frozen ring as it compacts, so the
//! second to fourth column bands from the ring stand higher than the interior; [`EDGE_LIFT`]
//! takes that height off their granule counts (`measure_edge_band` prints the bands and the
//! lift that would level them), and the ring's top stands 0.5 d below the surface
//! (`RING_TOP_BELOW_SURFACE` in to_granules.rs). `a_small_patch_keeps_its_edge_and_volume`
//! holds a 5 m patch at 0.25 m, 1 m deep, to its bounds with these constants.
//!
//! A patch is not shown before its drag is released (`SettlingDrag::active_frames`, 60
//! frames: the manager's settling lasts at least that long). The constants depend on the
//! material and the stepper: re-measure them when either changes. A material other than sand
//! packs differently; pass its own [`Calibration`] in [`super::ToGranulesOptions::calibration`].

use crate::granular::material::{GranularModel, SettlingDrag};

/// The settling drag of a converted patch (measured, see the module documentation).
pub const SETTLING_DRAG: SettlingDrag = SettlingDrag {
    rate: 2.0,
    hold_frames: 50,
    release_frames: 10,
};

/// Constants of the stacking, sim units (particle diameters).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Calibration {
    /// Horizontal spacing of the granule columns, diameters (default:
    /// [`COLUMN_SPACING`]).
    pub column_spacing: f32,
    /// Vertical spacing at which the granules of a column are placed before settling,
    /// diameters (default: [`PLACING_SPACING`]).
    pub placing_spacing: f32,
    /// Bed volume per granule once settled, as the depth render sees it, diameters^3
    /// (default: [`VOLUME_PER_GRANULE`]).
    pub volume_per_granule: f32,
    /// Height of the rendered surface above the bulk level of a settled bed, diameters
    /// (default: [`SURFACE_OFFSET`]).
    pub surface_offset: f32,
    /// Uniform horizontal jitter of the column positions, +- diameters (default:
    /// [`COLUMN_JITTER`]).
    pub jitter: f32,
    /// Extra rendered surface height per unit of slope (`tan` of the slope angle), diameters
    /// (default: [`SLOPE_OFFSET`]).
    pub slope_offset: f32,
    /// The settling drag the converted patch's simulation applies while its bed packs
    /// (default: [`SETTLING_DRAG`]; off in [`Calibration::undamped`]);
    /// [`super::GranulePatch::sim_config`] sets it into the material.
    pub settling: SettlingDrag,
    /// Height taken off the live columns next to the frozen ring, by column band (`k`: the
    /// columns between it and the ring), diameters (default: [`EDGE_LIFT`]): the bed hangs a
    /// little on the ring as it compacts, so those columns stand higher than the interior.
    pub edge_lift: [f32; EDGE_BANDS],
}

/// Column bands next to the frozen ring that [`Calibration::edge_lift`] corrects.
pub const EDGE_BANDS: usize = 4;
/// The edge correction by column band from the ring, diameters (measured, see the module
/// documentation). The first band is not corrected: it stands low, next to the ring, and
/// more granules there hang on it and raise the bands behind it.
pub const EDGE_LIFT: [f32; EDGE_BANDS] = [0.0, 0.05, 0.07, 0.03];

/// Horizontal spacing of the columns, diameters. Above the `sqrt 2` at which two granules of
/// the reference orientation touch side by side, with room for the jitter.
pub const COLUMN_SPACING: f32 = 1.5;
/// Vertical placing spacing, diameters: two granules of the reference orientation touch one
/// above the other at `sqrt 2`; the small gap lets each layer drop into place.
pub const PLACING_SPACING: f32 = 1.45;
/// Settled bed volume per granule, diameters^3, with the settling drag (measured, see the
/// module documentation): a sphere packing fraction of `4 (pi / 6) / 3.236 = 0.65`.
pub const VOLUME_PER_GRANULE: f32 = 3.236;
/// Rendered surface above the bulk level, diameters, with the settling drag (measured).
pub const SURFACE_OFFSET: f32 = 0.437;
/// Column jitter, +- diameters.
pub const COLUMN_JITTER: f32 = 0.03;
/// Extra rendered surface height per unit of slope, diameters (measured, see the module
/// documentation): on a slope the columns stand a step of `column_spacing * tan` apart and the
/// top view sees the upper edge of each step, so the rendered surface of a settled bed stands
/// higher than on flat ground.
pub const SLOPE_OFFSET: f32 = 0.25;

impl Default for Calibration {
    fn default() -> Self {
        Self {
            column_spacing: COLUMN_SPACING,
            placing_spacing: PLACING_SPACING,
            volume_per_granule: VOLUME_PER_GRANULE,
            surface_offset: SURFACE_OFFSET,
            jitter: COLUMN_JITTER,
            slope_offset: SLOPE_OFFSET,
            settling: SETTLING_DRAG,
            edge_lift: EDGE_LIFT,
        }
    }
}

impl Calibration {
    /// The default: the bed settles under the settling drag [`SETTLING_DRAG`], with its
    /// constants (see the module documentation): 3.236 d^3, surface 0.437 d, slope 0.25.
    pub fn damped() -> Self {
        Self::default()
    }
    /// The calibration of a bed settled without the settling drag (the paper's plain
    /// settling), with its own constants: 3.268 d^3, surface 0.272 d, slope 0.40. A 30-degree
    /// bed reshapes while it packs without the drag (see tests/convert_roundtrip.rs).
    pub fn undamped() -> Self {
        Self {
            volume_per_granule: 3.268,
            surface_offset: 0.272,
            slope_offset: 0.40,
            settling: SettlingDrag::OFF,
            ..Self::default()
        }
    }
    /// The calibration of a bed settled by the position-based model under the settling drag,
    /// with its own constants (see the module documentation): 3.195 d^3, surface 0.534 d,
    /// slope 0.35.
    pub fn position_based() -> Self {
        Self {
            volume_per_granule: 3.195,
            surface_offset: 0.534,
            slope_offset: 0.35,
            ..Self::default()
        }
    }
    /// The calibration measured with the settling of `model`: [`Calibration::damped`] for the
    /// DEM, [`Calibration::position_based`] for the position-based model.
    pub fn for_model(model: GranularModel) -> Self {
        match model {
            GranularModel::Dem => Self::damped(),
            GranularModel::Pbd => Self::position_based(),
        }
    }
    /// Granules in a column of `height` diameters (bedrock to surface) on flat ground,
    /// fractional.
    pub fn granules_per_column(&self, height: f32) -> f32 {
        self.granules_per_column_on_slope(height, 0.0)
    }
    /// Granules in a column of `height` diameters on ground of slope `tan` (the tangent of
    /// the slope angle), fractional.
    pub fn granules_per_column_on_slope(&self, height: f32, tan: f32) -> f32 {
        ((height - self.surface_offset - self.slope_offset * tan)
            * self.column_spacing
            * self.column_spacing
            / self.volume_per_granule)
            .max(0.0)
    }
    /// Settled height of one granule in a column, diameters (`volume / spacing^2`).
    pub fn settled_layer(&self) -> f32 {
        self.volume_per_granule / (self.column_spacing * self.column_spacing)
    }
}
