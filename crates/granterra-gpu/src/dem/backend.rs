//! [`GranularBackend`] on the GPU: a [`GpuDemSim`] behind the trait the terrain manager uses.

use std::sync::Arc;

use granterra_core::granular::GranularError;
use granterra_core::granular::backend::{BackendStats, BodyState, GranularBackend, UploadChunk};
use granterra_core::granular::sim::{FrameStats, SimConfig};

use super::{DemError, DemPipelines, GpuDemSim};
use crate::GpuContext;

/// The GPU backend. Device errors come back as `GranularError::Io { path: "gpu", .. }`.
#[derive(Debug)]
pub struct GpuBackend {
    ctx: GpuContext,
    pipes: Arc<DemPipelines>,
    sim: Option<GpuDemSim>,
    last: FrameStats,
}

impl GpuBackend {
    /// A backend with its stages compiled and nothing allocated.
    pub fn new(ctx: &GpuContext) -> Result<Self, DemError> {
        Ok(Self {
            ctx: ctx.clone(),
            pipes: Arc::new(DemPipelines::new(ctx)?),
            sim: None,
            last: FrameStats::default(),
        })
    }
    /// The simulation, once allocated.
    pub fn sim(&self) -> Option<&GpuDemSim> {
        self.sim.as_ref()
    }
    /// The simulation, mutable.
    pub fn sim_mut(&mut self) -> Result<&mut GpuDemSim, GranularError> {
        self.sim.as_mut().ok_or(GranularError::NotAllocated)
    }
    /// The adapter's name.
    pub fn adapter_name(&self) -> &str {
        self.ctx.adapter_name()
    }
}

impl GranularBackend for GpuBackend {
    fn allocate(&mut self, config: SimConfig) -> Result<(), GranularError> {
        self.sim = None;
        if config.material.model != granterra_core::granular::GranularModel::Dem {
            return Err(GranularError::Unsupported(
                "the position-based model on the GPU backend (it steps the DEM)",
            ));
        }
        self.sim = Some(
            GpuDemSim::with_pipelines(&self.ctx, self.pipes.clone(), &config)
                .map_err(DemError::into_granular)?,
        );
        Ok(())
    }

    fn upload(&mut self, chunk: &UploadChunk) -> Result<(), GranularError> {
        self.sim_mut()?
            .upload(chunk)
            .map_err(DemError::into_granular)
    }

    fn step_frame(&mut self) -> Result<FrameStats, GranularError> {
        let s = self
            .sim_mut()?
            .step_frame()
            .map_err(DemError::into_granular)?;
        self.last = s;
        Ok(s)
    }

    fn remove_body(&mut self, body: u32) -> Result<(), GranularError> {
        self.sim_mut()?
            .remove_body(body)
            .map_err(DemError::into_granular)?;
        Ok(())
    }

    fn wake(&mut self) -> Result<(), GranularError> {
        self.sim_mut()?.wake().map_err(DemError::into_granular)
    }

    fn read_positions(&mut self, out: &mut Vec<[f32; 3]>) -> Result<(), GranularError> {
        self.sim_mut()?
            .read_positions(out)
            .map_err(DemError::into_granular)
    }

    fn read_bodies(&mut self, out: &mut Vec<BodyState>) -> Result<(), GranularError> {
        self.sim_mut()?
            .read_bodies(out)
            .map_err(DemError::into_granular)
    }

    fn stats(&self) -> BackendStats {
        match &self.sim {
            None => BackendStats::default(),
            Some(sim) => BackendStats {
                particles: sim.particles(),
                bodies: sim.bodies(),
                substeps_per_frame: sim.substeps_per_frame(),
                kinetic_energy: self.last.kinetic_energy,
                at_rest: self.last.at_rest,
                bytes: sim.gpu_bytes().total() as usize,
            },
        }
    }
}
