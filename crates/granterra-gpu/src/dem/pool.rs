//! A pool of pre-allocated GPU simulations, all stepped in one queue submission per frame.

use std::sync::Arc;

use granterra_core::granular::sim::{FrameStats, SimConfig};

use super::{DemError, DemPipelines, GpuDemSim};
use crate::GpuContext;

/// One simulation's result of a pool frame: its index and its statistics or error.
pub type SimFrame = (usize, Result<FrameStats, DemError>);

/// N simulations, each with its own buffers at the capacity of one configuration, sharing the
/// compiled stages. A simulation is acquired for a patch and released back; memory does not
/// change with use.
#[derive(Debug)]
pub struct GpuDemPool {
    ctx: GpuContext,
    template: SimConfig,
    sims: Vec<GpuDemSim>,
    active: Vec<bool>,
}

impl GpuDemPool {
    /// Allocates `count` simulations of `config`'s capacities (refused as a whole when one
    /// does not fit the adapter).
    pub fn new(ctx: &GpuContext, count: usize, config: &SimConfig) -> Result<Self, DemError> {
        let pipes = Arc::new(DemPipelines::new(ctx)?);
        let sims = (0..count)
            .map(|_| GpuDemSim::with_pipelines(ctx, pipes.clone(), config))
            .collect::<Result<Vec<_>, _>>()?;
        Ok(Self {
            ctx: ctx.clone(),
            template: config.clone(),
            active: vec![false; count],
            sims,
        })
    }

    /// Number of simulations.
    pub fn len(&self) -> usize {
        self.sims.len()
    }
    /// Whether the pool holds no simulation.
    pub fn is_empty(&self) -> bool {
        self.sims.is_empty()
    }
    /// Simulations in use.
    pub fn active_count(&self) -> usize {
        self.active.iter().filter(|a| **a).count()
    }

    /// Takes a free simulation for a patch (empty, stepping), or `None` when all are in use
    /// (the caller counts it).
    pub fn acquire(&mut self) -> Option<usize> {
        let k = self.active.iter().position(|a| !a)?;
        self.active[k] = true;
        Some(k)
    }

    /// Returns a simulation to the pool, emptied in place ([`GpuDemSim::reset`]): no buffer is
    /// freed or created, so the pool's memory never changes with use.
    pub fn release(&mut self, k: usize) -> Result<(), DemError> {
        if k >= self.sims.len() || !self.active[k] {
            return Ok(());
        }
        self.sims[k].reset()?;
        self.active[k] = false;
        Ok(())
    }

    /// The configuration every simulation of the pool was allocated with.
    pub fn config(&self) -> &SimConfig {
        &self.template
    }

    /// A simulation.
    pub fn sim(&self, k: usize) -> Option<&GpuDemSim> {
        self.sims.get(k)
    }
    /// A simulation, mutable (to upload bodies or wake it).
    pub fn sim_mut(&mut self, k: usize) -> Option<&mut GpuDemSim> {
        self.sims.get_mut(k)
    }

    /// Steps every active simulation one frame: one encoder, one compute pass per simulation,
    /// one submission, no waiting. Returns each active simulation's statistics (or error) with
    /// its index.
    pub fn step_frame(&mut self) -> Result<Vec<SimFrame>, DemError> {
        self.ctx.check()?;
        let mut encoder = self
            .ctx
            .device
            .create_command_encoder(&wgpu::CommandEncoderDescriptor {
                label: Some("dem pool frame"),
            });
        let mut slots = Vec::new();
        for (k, sim) in self.sims.iter_mut().enumerate() {
            if self.active[k] && sim.fault().is_none() {
                let stepped = sim.will_step();
                slots.push((k, stepped, sim.encode_frame(&mut encoder)));
            }
        }
        self.ctx.queue.submit([encoder.finish()]);
        for &(k, _, slot) in &slots {
            self.sims[k].after_submit(slot);
        }
        self.ctx
            .device
            .poll(wgpu::PollType::Poll)
            .map_err(crate::GpuError::from)?;
        Ok(slots
            .into_iter()
            .map(|(k, stepped, _)| (k, self.sims[k].finish_frame(stepped)))
            .collect())
    }
}
