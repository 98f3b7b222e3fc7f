//! The wgpu compute backend of the granular model: the CPU reference stepper's stages
//! (`granterra_core::granular::{grid, kernels}`) as WGSL compute stages of the same names.
//!
//! One substep is `grid_clear`, `grid_count` (atomic counts and ranks, the only atomics),
//! `prefix_scan` (workgroup scans, block sums, add), `grid_scatter` (+ `grid_cell_sort`, which
//! makes the order within a cell that of the CPU's stable scatter), `grid_reorder`,
//! `contact_forces` (gather over the 27 cells, one invocation per sorted particle),
//! `body_reduce` (one invocation per granule, one workgroup per object), `integrate` (from one
//! copy of the body state into the other) and `particle_update`; once per frame `rest_detect`
//! (+ `rest_finish`), which also writes the indirect dispatch arguments of the next frame so a
//! patch at rest stops stepping on the GPU itself. Statistics return through a ring of staging
//! buffers, a frame or two late; no buffer is created and nothing waits per frame.
//!
//! - [`sim::GpuDemSim`]: one simulation, capacity fixed at creation.
//! - [`pool::GpuDemPool`]: N pre-allocated simulations stepped in one submission per frame.
//! - [`backend::GpuBackend`]: `GranularBackend` on the GPU.
//! - [`bench`]: the `dem` benchmark on the GPU.
//! - [`layout`]: the Pod mirrors of the WGSL structs; [`pipelines`]: the compiled stages.
//!
//! Design notes and memory figures: docs/dem-gpu.md.

pub mod backend;
pub mod bench;
pub mod layout;
pub mod pipelines;
pub mod pool;
pub mod sim;

pub use backend::GpuBackend;
pub use pipelines::DemPipelines;
pub use pool::{GpuDemPool, SimFrame};
pub use sim::{DemBuffer, GpuBytes, GpuDemSim, Stage};

use granterra_core::granular::GranularError;

use crate::GpuError;

/// Errors of the GPU DEM backend.
#[derive(Debug, thiserror::Error)]
pub enum DemError {
    /// Bad configuration, capacity, body or a simulation fault (as the CPU stepper reports it).
    #[error(transparent)]
    Granular(#[from] GranularError),
    /// The device: lost, validation or out-of-memory errors, readback failures.
    #[error(transparent)]
    Gpu(#[from] GpuError),
    /// A capacity needs more than an adapter (or backend) limit allows.
    #[error("{what} needs {requested}, over the limit {limit} = {max}")]
    Limit {
        /// What needs it (e.g. `buffer history (2000000 particles, ...)`).
        what: String,
        /// The limit's name (e.g. `max_storage_buffer_binding_size`).
        limit: &'static str,
        /// The amount needed.
        requested: u64,
        /// The limit's value.
        max: u64,
    },
}

impl DemError {
    /// The error as a [`GranularError`] for the backend trait: granular errors as they are,
    /// device errors and limits as `Io { path: "gpu", .. }` with the message.
    pub fn into_granular(self) -> GranularError {
        match self {
            DemError::Granular(e) => e,
            other => GranularError::Io {
                path: "gpu".into(),
                message: other.to_string(),
            },
        }
    }
}
