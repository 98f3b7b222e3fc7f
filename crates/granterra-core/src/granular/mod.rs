//! The granular model and the deterministic CPU reference stepper.
//!
//! Granules are rigid tetrahedra of four touching spheres of diameter 1 (sim units); objects
//! are rigid bodies of many particles with mass and inertia given from outside. Contacts between
//! particles of different bodies follow Bell, Yu & Mucha 2005 (Hertzian normal spring with
//! viscoelastic damping, velocity-capped shear), with an optional Cundall-Strack tangential
//! spring ([`material::ShearModel::Spring`]) that holds a pile at its angle of repose.
//!
//! One substep runs these stages, each a plain-slice function that the GPU backend mirrors in
//! WGSL under the same name: [`grid::grid_clear`], [`grid::grid_count`], [`grid::prefix_scan`],
//! [`grid::grid_scatter`] (+ [`grid::grid_reorder`]), [`kernels::contact_forces`],
//! [`kernels::body_reduce`], [`kernels::integrate`], [`kernels::particle_update`]; once per
//! frame [`kernels::rest_detect`]. All accumulation is gather-style, so a run is bit-identical
//! across runs and thread counts.
//!
//! - [`sim::GranularSim`]: one patch simulation (20 ms frames, stable substeps, rest and wake,
//!   faults).
//! - [`backend::GranularBackend`]: the interface the terrain manager and the GPU backend share.
//! - [`lab`]: laboratory set-ups (`[[block]]` of granules on flat ground) for the CLI.
//! - [`bench`]: the `dem` benchmark.

pub mod backend;
pub mod bench;
pub mod boundary;
pub mod experiment;
pub mod grid;
pub mod kernels;
pub mod lab;
pub mod material;
pub mod neighbors;
pub mod pbd;
pub mod sim;
pub mod state;

pub use backend::{BackendStats, BodyInit, BodyState, CpuBackend, GranularBackend, UploadChunk};
pub use boundary::{Bedrock, Container, ContainerShape, Walls};
pub use lab::{BlockSpec, Ground, GroundSurface, LabEvent, LabSim};
pub use material::{GranularModel, Material, MaterialSpec, PbdMaterial, Preset, ShearModel};
pub use sim::{Energy, FrameStats, GranularSim, SimConfig, SubstepSlice};
pub use state::{BodyKind, State};

/// Seconds the world advances per frame (the paper's fixed 20 ms step).
pub const FRAME_DT: f32 = 0.02;
/// Particle diameter in sim units.
pub const PARTICLE_DIAMETER: f32 = 1.0;
/// Particle radius in sim units.
pub const PARTICLE_RADIUS: f32 = 0.5;

/// Errors of the granular subsystem.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum GranularError {
    /// A parameter is NaN, infinite, non-positive or otherwise out of range.
    #[error("{field} = {value}: {reason}")]
    InvalidParameter {
        /// The field, e.g. `material.friction` or `block[1].radius_m`.
        field: String,
        /// The offending value (NaN where a vector is not finite).
        value: f32,
        /// What is wrong.
        reason: &'static str,
    },
    /// More bodies or particles than the capacity fixed at creation.
    #[error("{what} capacity {capacity} exceeded: {requested} requested")]
    CapacityExceeded {
        /// `"bodies"` or `"particles"`.
        what: &'static str,
        /// The capacity.
        capacity: usize,
        /// How many were asked for.
        requested: usize,
    },
    /// A block does not lie inside the patch / ground.
    #[error("{field}: {reason}")]
    BlockOutside {
        /// The block, e.g. `block[0]`.
        field: String,
        /// How it leaves the ground.
        reason: String,
    },
    /// A body id that does not exist.
    #[error("no body {0}")]
    NoSuchBody(u32),
    /// The simulation produced a NaN or infinity and was stopped.
    #[error("simulation fault in frame {frame}: body {body} has a non-finite state")]
    NonFinite {
        /// Frame in which it happened.
        frame: u64,
        /// First body found non-finite.
        body: u32,
    },
    /// The sim was stopped by an earlier fault and does not step any more.
    #[error("simulation stopped by an earlier fault: {0}")]
    Faulted(Box<GranularError>),
    /// A long run (a laboratory experiment) was stopped by its caller.
    #[error("stopped before its end")]
    Stopped,
    /// The backend cannot do this (e.g. remove a body from a running simulation).
    #[error("not supported by this backend: {0}")]
    Unsupported(&'static str),
    /// The backend has no simulation allocated.
    #[error("no simulation allocated")]
    NotAllocated,
    /// Writing an output file failed.
    #[error("writing {path}: {message}")]
    Io {
        /// The file.
        path: String,
        /// The I/O error.
        message: String,
    },
}
