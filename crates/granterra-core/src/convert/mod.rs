//! The terrain manager's conversions between the heightfield and a patch of granules.
//!
//! - [`to_granules`]: a square region of the heightfield becomes columns of granules stacked
//!   from the bedrock (the heightfield minus the patch depth) up to the sampled height, with a
//!   ring of frozen boundary granules around it, delivered as byte-sized [`GranuleChunk`]s for
//!   an upload spread over several frames. The number of granules per column comes from the
//!   measured packing of the CPU stepper ([`calibration`]), so that the settled surface sits at
//!   the heightfield's height.
//! - [`to_heightfield`]: the particles back into the heightfield: a top-down orthographic
//!   depth render of sphere impostors ([`depth_render`], the CPU reference of the GPU pass),
//!   depth to height with the paper's `height = y_camera - n - z (f - n)`, sampled at the
//!   heightfield's points, the 3x3 Gaussian, spliced in with `write_region` and blended along
//!   the border with `gaussian_3x3_border` ([`splice_depth`]).
//!
//! Both directions share a [`PatchSpec`] (centre, size, particle scale, depth, metres) and the
//! sim frame it defines: `world = origin_m + s * sim` with `origin_m` at the patch's lower x/z
//! corner and the lowest bedrock height ([`PatchFrame`]).

pub mod bench;
pub mod calibration;
mod depth;
pub mod particles;
mod patch;
mod to_granules;
mod to_heightfield;

pub use depth::{DepthImage, OrthoCamera, depth_render, height_from_depth};
pub(crate) use depth::{rasterise_rows, sorted_by_z};
pub use particles::{ParticleFileError, ParticleSet, read_particles, write_particles};
pub use patch::{PatchFrame, PatchSpec};
pub use to_granules::{
    GRANULE_RECORD_BYTES, GranuleChunk, GranulePatch, GranuleRecord, ToGranulesOptions, to_granules,
};
pub use to_heightfield::{
    SampledDepth, Smoothing, SpliceReport, ToHeightfieldOptions, camera_for_patch,
    sample_depth_in_window, splice_depth, splice_sampled, to_heightfield,
};

use crate::granular::GranularError;
use crate::heightfield::HeightfieldError;

/// Errors of the conversions.
#[derive(Debug, thiserror::Error)]
pub enum ConvertError {
    /// A number of the input is NaN, infinite, zero or negative where it must be positive, or
    /// otherwise out of range.
    #[error("{field} = {value}: {reason}")]
    InvalidParameter {
        /// The input, e.g. `patch.size_m` or `options.resolution`.
        field: &'static str,
        /// The offending value.
        value: f64,
        /// What is wrong and what is accepted.
        reason: &'static str,
    },
    /// The patch does not lie inside the heightfield.
    #[error(
        "patch x {x0}..{x1} m, z {z0}..{z1} m lies outside the heightfield \
         (x {hx0}..{hx1} m, z {hz0}..{hz1} m)"
    )]
    RegionOutside {
        /// Lower x of the patch, metres.
        x0: f32,
        /// Upper x of the patch, metres.
        x1: f32,
        /// Lower z of the patch, metres.
        z0: f32,
        /// Upper z of the patch, metres.
        z1: f32,
        /// Lower x of the heightfield, metres.
        hx0: f32,
        /// Upper x of the heightfield, metres.
        hx1: f32,
        /// Lower z of the heightfield, metres.
        hz0: f32,
        /// Upper z of the heightfield, metres.
        hz1: f32,
    },
    /// The patch covers no heightfield sample (it is smaller than a cell).
    #[error("patch of {size_m} m covers no heightfield sample (cell size {cell_m} m)")]
    NoSamples {
        /// The patch size, metres.
        size_m: f32,
        /// The heightfield's cell size, metres.
        cell_m: f32,
    },
    /// The patch would hold more granules than allowed.
    #[error("patch needs {requested} granules, more than the limit of {limit}")]
    TooManyGranules {
        /// Granules the patch needs (live and frozen).
        requested: usize,
        /// The limit ([`ToGranulesOptions::max_granules`]).
        limit: usize,
    },
    /// A particle position handed to the depth render is NaN or infinite.
    #[error("particle {index} has a non-finite position")]
    NonFiniteParticle {
        /// Index of the particle in the input slice.
        index: usize,
    },
    /// A depth image does not match its stated size.
    #[error("depth image of {width} x {height} holds {got} values")]
    DepthImageSize {
        /// Pixels along x.
        width: u32,
        /// Pixels along z.
        height: u32,
        /// Values provided.
        got: usize,
    },
    /// A splice's sampled heights or terrain window do not fit its patch.
    #[error("{0}")]
    Mismatch(String),
    /// Writing into the heightfield failed.
    #[error("heightfield: {0}")]
    Heightfield(#[from] HeightfieldError),
    /// The granular model refused a set-up (material, capacity).
    #[error("granular: {0}")]
    Granular(#[from] GranularError),
}

/// Checks that `value` is positive and finite.
pub(crate) fn positive(field: &'static str, value: f32) -> Result<(), ConvertError> {
    if value.is_finite() && value > 0.0 {
        Ok(())
    } else {
        Err(ConvertError::InvalidParameter {
            field,
            value: f64::from(value),
            reason: "must be positive and finite",
        })
    }
}

/// Checks that `value` is finite.
pub(crate) fn finite(field: &'static str, value: f32) -> Result<(), ConvertError> {
    if value.is_finite() {
        Ok(())
    } else {
        Err(ConvertError::InvalidParameter {
            field,
            value: f64::from(value),
            reason: "must be finite",
        })
    }
}
