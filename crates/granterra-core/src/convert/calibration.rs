//! The packing constants that make a settled stack's surface sit at the heightfield's height.
//!
//! Measured with the CPU stepper (sand preset) by `tests/convert_calibrate.rs` (an ignored
//! test that prints the numbers): flat patches of two depths are stacked, settled until at
//! rest, rendered top-down and sampled like [`super::to_heightfield`] does. The rendered
//! surface above the bedrock, `H`, is linear in the granules per unit area `n / a^2`:
//! `H = volume_per_granule * n / a^2 + surface_offset`; the two runs give both constants.
//!
//! Without the drag ([`Calibration::undamped`]), measured (4 and 8 diameters deep, 40 x 40
//! diameter patch, 1 m cells, 0.25 m particles,
//! the sand preset with friction 1.0 and rolling resistance 0.3): after 100 frames
//! 3.298 d^3 and 0.356 d, after 200 frames 3.292 d^3 and 0.361 d (the surface stops sinking
//! after about 100 frames). With the earlier sand (friction 0.5, no rolling resistance) the
//! same runs gave 3.18 d^3 and 0.36 d.
//!
//! The default ([`Calibration::default`], also [`Calibration::damped`]): the same measurement
//! with the settling drag [`SETTLING_DRAG`]
//! (0.5 / t0 for 40 frames, released over 20; see [`SettlingDrag`]) gave 3.174 d^3 and
//! 0.570 d after 100 frames, 3.172 d^3 and 0.572 d after 200: the damped bed packs denser in
//! the bulk but its top stands higher. Round trips (tests/convert_roundtrip.rs) with 3.17 /
//! 0.57 / 0.34 came out 0.017 d low on flat ground and 0.036 d low at 30 degrees (the border
//! band included in the volume), so the surface and slope offsets are 0.56 and 0.32 (0.55 /
//! 0.31 gave +0.042 d at 20 degrees: the rounded granule counts move a run's mean by a few
//! hundredths of a diameter). With it the 40 d test patch's round trips pass at 30 degrees
//! (0.061 d, -0.86%; 0.13 d without). The drag was chosen by round trips at 30 degrees (RMS
//! about the mean, 100 frames, the undamped constants): none 0.128 / 0.135 d (seeds 0 / 1),
//! 0.5 / t0 0.088 / 0.104 d, 1 / t0 0.088-0.094 d, 2, 4 and 8 / t0 0.100, 0.103 and 0.106 d
//! (seed 0); printed by `measure_settling` in tests/convert_calibrate.rs.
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
    rate: 0.5,
    hold_frames: 40,
    release_frames: 20,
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
/// module documentation): a sphere packing fraction of `4 (pi / 6) / 3.17 = 0.66`.
pub const VOLUME_PER_GRANULE: f32 = 3.17;
/// Rendered surface above the bulk level, diameters, with the settling drag (measured).
pub const SURFACE_OFFSET: f32 = 0.55;
/// Column jitter, +- diameters.
pub const COLUMN_JITTER: f32 = 0.03;
/// Extra rendered surface height per unit of slope, diameters (measured): on a slope the
/// columns stand a step of `column_spacing * tan` apart and the top view sees the upper edge
/// of each step, so the rendered surface of a settled bed stands higher than on flat ground.
/// Round trips 4 diameters deep left the surface 0.158 d high at 20 degrees and 0.241 d high
/// at 30 degrees without this term and without the settling drag; with 0.42 it stood 0.046 d
/// and 0.044 d low (removing granules also removes some of the creep), which interpolates to
/// 0.33-0.35 undamped ([`Calibration::undamped`]: 0.34); with the drag 0.32.
pub const SLOPE_OFFSET: f32 = 0.32;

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
    /// constants (see the module documentation): 3.17 d^3, surface 0.55 d, slope 0.32.
    pub fn damped() -> Self {
        Self::default()
    }
    /// The calibration of a bed settled without the settling drag (the paper's plain
    /// settling), with its own constants: 3.30 d^3, surface 0.36 d, slope 0.34. Sloped beds
    /// creep downhill while they pack without the drag (30 degrees: 0.116 d RMS, see
    /// tests/convert_roundtrip.rs).
    pub fn undamped() -> Self {
        Self {
            volume_per_granule: 3.30,
            surface_offset: 0.36,
            slope_offset: 0.34,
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
