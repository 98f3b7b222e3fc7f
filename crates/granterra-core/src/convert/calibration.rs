//! The packing constants that make a settled stack's surface sit at the heightfield's height.
//!
//! Measured with the CPU stepper (sand preset) by `tests/convert_calibrate.rs` and
//! `tests/convert_material_trial.rs` (ignored tests that print the numbers): flat patches of
//! two depths are stacked, settled, rendered top-down and sampled like
//! [`super::to_heightfield`] does. The rendered surface above the bedrock, `H`, is linear in
//! the granules per unit area `n / a^2`: `H = volume_per_granule * n / a^2 + surface_offset`;
//! the two runs give both constants.
//!
//! The sand preset is friction 0.2, rolling resistance 0.1, on bedrock 0.6 / 0.2 (calibrated
//! to pour at 30-35 degrees, docs/dem-repose.md). Its constants:
//! - The default ([`Calibration::default`], also [`Calibration::damped`]), with the settling
//!   drag [`SETTLING_DRAG`] (2 / t0 for 50 frames, released over 10; see [`SettlingDrag`]):
//!   3.105 d^3, surface 0.414 d, slope 0.37. The flat measurement (4 and 8 diameters deep,
//!   40 x 40 diameter patch, 1 m cells, 0.25 m particles, 100 frames) gives 3.120 d^3 and
//!   0.445 d; round trips with 3.105 / 0.414 (measured for friction 0.25 / rolling 0.1)
//!   come back flat within -0.007..-0.012 d of the terrain (seeds 0-2), so those are kept.
//!   The slope offset zeroes the 20- and 30-degree means between them (0.39: 20 degrees
//!   -0.008..-0.024 d; 0.42: both lower by 0.013 and 0.024 d). Round trips (seeds 0, 1, 2;
//!   RMS d / volume): flat 0.031-0.038 / -0.32..-0.47%, 20 degrees 0.056-0.066 /
//!   +0.05..+0.32%, 30 degrees 0.079-0.082 / -0.06..+0.40%, rough 0.053-0.058 /
//!   +0.07..+0.41% (the 30-degree bed's centroid goes 0.3-0.5 d downhill and still creeps
//!   after the drag).
//! - The drag was chosen by 30-degree round trips with this material (`hold + release`
//!   frames): 0.5 / t0 for 40 + 20 (the former drag) 0.107 d (0.112-0.116 d in other
//!   sittings); 1 / t0 for 40 + 20 0.080 d; 2 / t0 for 40 + 20 0.075-0.081 d with 20 degrees
//!   at up to -0.96%; 3 / t0 for 45 + 15 20 degrees at -0.90..-1.08%; 2 / t0 for 60 + 20
//!   0.064-0.066 d (but 20 frames longer to settle). 2 / t0 for 50 + 10 keeps the former
//!   60 frames.
//! - Without the drag ([`Calibration::undamped`], the paper's plain settling): 3.0946 d^3
//!   measured, the surface 0.353 d (the measured 0.393 less the flat round trip's -0.040 d
//!   mean), slope 0.40. Its 30-degree bed flows (0.2 d and more).
//!
//! The former preset (friction 1.0, rolling 0.3, poured at 44 degrees) had 3.17 d^3 / 0.55 d
//! / 0.32 with the drag 0.5 / t0 for 40 + 20 frames (flat 0.045 d / -0.97%, 30 degrees
//! 0.071 d / -0.00%) and 3.30 / 0.36 / 0.34 without it (30 degrees 0.116 d). The sections
//! below were measured with it; their mechanisms hold, their digits are its.
//!
//! Since the frozen ring is placed after the live granules (below), its surface offset is
//! 0.55: flat 0.045 d / -0.97%, 30 degrees 0.071 d / -0.00% (0.56 gave flat -1.17% with the
//! ring top at 0.6 d; 0.53 and 0.54 gave 30 degrees +1.32% and +1.62%: the rounded granule
//! counts swing these runs by about 1%, so the margins are thin).
//!
//! It is the default ([`Calibration::default`]; the plain settling is
//! [`Calibration::undamped`]): without the drag a 30-degree bed creeps downhill while it packs
//! (round trip 0.116 d RMS, +1.22%, against the 0.1 d target). With it, the terrain manager's
//! 5 m patches 0.75 m deep (20 d, 3 d) on 0.5 m cells come back at -0.19% (undamped +2.2%),
//! and ten cycles per site (tests/manager_lifecycle.rs) drift +0.0177 m on average over the
//! field, +0.260 m at most (undamped +0.0271 / +0.237 m). Beds under 3 d are over-filled by
//! this linear law with or without the drag (the frozen base and single-granule columns do
//! not pack): damped 2 d +7.1%, 2.5 d +9.4% (5 m patch, 0.5 m cells). A patch is not shown
//! before its drag is released (`SettlingDrag::active_frames`, 60 frames: the manager's
//! settling lasts at least that long).
//!
//! The edge (`edge_lift`, docs/STATUS.md issue 6): small patches gained sand next to the
//! frozen ring (5 m at 0.25 m, 1 m deep, 0.25 m cells: +3.11%, samples 1-5 from the edge
//! +0.07..+0.27 d). Measured cause: the ring, placed before the live granules, lifted every
//! live granule next to it that it would have touched by a lattice step (at 1 m deep the
//! first live column band started 1.0 d higher than the interior, at 2 m deep 4.8 d), and those
//! columns hung on the frozen ring by friction as they dropped (a ring without friction,
//! an experiment in the contact law, gave +0.88% instead of +3.30%, seeds 0-2). The ring is
//! now placed last, each granule turned clear of the live ones (with its top still 0.85 d
//! below the surface: +0.41% at 1 m deep, +0.58% for a 10 m patch, -2.08% instead of
//! +14.08% at 2 m deep); what remains is a hang of the second to fourth column bands of
//! +0.05..+0.10 d over the interior, taken off their granule counts by [`EDGE_LIFT`]
//! (`measure_edge_band` in tests/convert_calibrate.rs prints the bands and the lift that
//! would level them), and the ring's top raised to 0.5 d below the surface (see
//! `RING_TOP_BELOW_SURFACE` in to_granules.rs). With all three, seeds 0-2: 5 m 1 m deep
//! +0.77%, samples 1-5 from the edge +0.042 d (-0.58% / -0.001 d with the ring top at
//! 0.85 d, which left the 40 d flat round trip on 1 m cells at -2.19%). The constants depend on the material and the stepper:
//! re-measure them when either changes. A material other than sand packs differently; pass
//! its own [`Calibration`] in [`super::ToGranulesOptions::calibration`].

use crate::granular::material::SettlingDrag;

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
/// module documentation): a sphere packing fraction of `4 (pi / 6) / 3.105 = 0.67`.
pub const VOLUME_PER_GRANULE: f32 = 3.105;
/// Rendered surface above the bulk level, diameters, with the settling drag (measured).
pub const SURFACE_OFFSET: f32 = 0.414;
/// Column jitter, +- diameters.
pub const COLUMN_JITTER: f32 = 0.03;
/// Extra rendered surface height per unit of slope, diameters (measured): on a slope the
/// columns stand a step of `column_spacing * tan` apart and the top view sees the upper edge
/// of each step, so the rendered surface of a settled bed stands higher than on flat ground.
/// Round trips 4 diameters deep left the surface 0.158 d high at 20 degrees and 0.241 d high
/// at 30 degrees without this term and without the settling drag; with 0.42 it stood 0.046 d
/// and 0.044 d low (removing granules also removes some of the creep), which interpolates to
/// 0.33-0.35 undamped; with the drag 0.32 (the former preset). The sand preset with its drag:
/// 0.37 (module documentation).
pub const SLOPE_OFFSET: f32 = 0.37;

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
    /// constants (see the module documentation): 3.105 d^3, surface 0.414 d, slope 0.37.
    pub fn damped() -> Self {
        Self::default()
    }
    /// The calibration of a bed settled without the settling drag (the paper's plain
    /// settling), with its own constants: 3.0946 d^3, surface 0.353 d, slope 0.40. Sloped
    /// beds creep downhill while they pack without the drag (see tests/convert_roundtrip.rs).
    pub fn undamped() -> Self {
        Self {
            volume_per_granule: 3.0946,
            surface_offset: 0.353,
            slope_offset: 0.40,
            settling: SettlingDrag::OFF,
            ..Self::default()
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
