//! granterra-gpu: granterra on wgpu.
//!
//! - [`context`]: adapter and device selection (lavapipe where no GPU is), the GPU-test helper.
//! - [`camera`]: a perspective camera (reverse-Z depth).
//! - [`offscreen`]: colour + depth targets for headless frames, with readback to an image.
//! - [`clipmap`]: the GPU geometry clipmap terrain renderer and its benchmark.
//! - [`dem`]: the wgpu compute backend of the granular model (stages, pool, backend, bench).
//! - [`depth`]: the depth render of the granules -> heightfield conversion (sphere impostors,
//!   asynchronous read-back).
//! - [`render`]: particle patches (sphere impostors) and object meshes with the terrain, in the
//!   paper's or the masked compositing.
//!
//! Errors are [`GpuError`]s.

pub mod camera;
pub mod clipmap;
pub mod context;
pub mod dem;
pub mod depth;
mod error;
pub mod offscreen;
pub mod readback;
pub mod render;

pub use camera::Camera;
pub use context::{ContextOptions, GpuContext};
pub use error::GpuError;
pub use offscreen::OffscreenTarget;
