//! granterra-gpu: granterra on wgpu.
//!
//! - [`context`]: adapter and device selection (lavapipe where no GPU is).
//! - [`clipmap`]: the GPU geometry clipmap terrain renderer.

pub mod clipmap;
pub mod context;
