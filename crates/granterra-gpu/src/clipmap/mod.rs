//! The GPU geometry clipmap terrain renderer (Losasso & Hoppe 2004; Asirvatham & Hoppe,
//! GPU Gems 2 ch. 2, 2005).
//!
//! - [`geometry`]: level layout, footprints (blocks, ring fix-ups, L trims, degenerate ring,
//!   centre), level origins and trim positions, on the CPU.
//! - [`levels`]: the CPU mirror of the toroidal level height textures and the update plan
//!   (which texel strips a move or a heightfield edit rewrites).
//! - [`renderer`]: [`ClipmapRenderer`], the wgpu side (textures, buffers, shadow and terrain
//!   passes; shaders `common.wgsl`, `terrain.wgsl`, `shadow.wgsl` in this folder).
//! - [`bench`]: the measuring library behind `granterra bench clipmap` (the paper's Table 1).
//!
//! Heights at grid points outside the heightfield clamp to the nearest edge sample, and the
//! vertices there collapse onto the terrain's edge, so the terrain is drawn as exactly its
//! rectangle. Coarser levels point-sample the heightfield (no prefilter).

pub mod bench;
pub mod geometry;
pub mod levels;
pub mod renderer;

pub use geometry::{FootprintKind, LevelLayout, TrimPosition};
pub use levels::{ClipmapLevelsCpu, TexelRegion};
pub use renderer::{ClipmapOptions, ClipmapRenderer, RenderStats, UpdateStats};
