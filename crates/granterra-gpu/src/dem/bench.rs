//! The `dem` benchmark on the GPU: the CPU benchmark's settled bed, timed over K substeps.

use std::time::Instant;

use granterra_core::granular::FRAME_DT;
use granterra_core::granular::backend::{BodyInit, UploadChunk};
use granterra_core::granular::bench::{
    DemBenchOptions, DemBenchReport, peak_rss_bytes, process_cpu_s,
};
use granterra_core::granular::lab::LabSim;
use serde::Serialize;

use super::{DemError, GpuDemSim};
use crate::GpuContext;

/// What [`run`] measured: the CPU benchmark's report (`threads` is 0) with the adapter.
#[derive(Debug, Clone, Serialize)]
pub struct GpuDemBenchReport {
    /// The adapter's name.
    pub adapter: String,
    /// Seconds spent settling on the GPU (not timed).
    pub settle_s: f64,
    /// The fields of the CPU benchmark's report.
    #[serde(flatten)]
    pub report: DemBenchReport,
}

/// The bed of the CPU benchmark ([`granterra_core::granular::bench::bench_bed`]).
pub use granterra_core::granular::bench::bench_bed;

/// The bodies of a laboratory sim as one upload chunk (granules only).
pub fn lab_chunk(lab: &LabSim) -> UploadChunk {
    let b = &lab.sim().state().bodies;
    UploadChunk {
        bodies: (0..b.len())
            .map(|k| BodyInit::Granule {
                position: b.position[k],
                orientation: b.orientation[k],
                velocity: b.velocity[k],
                frozen: b.frozen[k],
            })
            .collect(),
    }
}

/// Builds the CPU benchmark's bed on the GPU, settles it for 75 frames (1.5 s, not timed),
/// then times `opts.steps` substeps, submitted a frame's worth at a time and waited for at the
/// end (wall clock: the context requests no timestamp-query feature).
pub fn run(ctx: &GpuContext, opts: &DemBenchOptions) -> Result<GpuDemBenchReport, DemError> {
    opts.validate()?;
    let lab = bench_bed(opts.granules)?;
    let mut sim = GpuDemSim::new(ctx, lab.sim().config())?;
    sim.upload(&lab_chunk(&lab))?;
    drop(lab);
    let settle_frames = 75u32;
    let t_settle = Instant::now();
    for _ in 0..settle_frames {
        sim.step_frame()?;
    }
    let settled = sim.sync()?;
    let settle_s = t_settle.elapsed().as_secs_f64();
    let sub = sim.substeps_per_frame();
    let cpu0 = process_cpu_s();
    let t0 = Instant::now();
    let mut left = opts.steps as u32;
    while left > 0 {
        let n = left.min(sub);
        sim.step_substeps(n)?;
        ctx.device
            .poll(wgpu::PollType::Poll)
            .map_err(crate::GpuError::from)?;
        left -= n;
    }
    ctx.wait_idle()?;
    let wall_s = t0.elapsed().as_secs_f64();
    let cpu_s = process_cpu_s().zip(cpu0).map(|(a, b)| a - b);
    let particles = sim.particles();
    let bytes = sim.gpu_bytes().total() as usize;
    let sim_s = opts.steps as f64 * (FRAME_DT as f64 / sub as f64);
    Ok(GpuDemBenchReport {
        adapter: ctx.adapter_name().to_string(),
        settle_s,
        report: DemBenchReport {
            model: granterra_core::granular::GranularModel::Dem,
            granules: sim.bodies(),
            particles,
            threads: 0,
            settle_frames,
            steps: opts.steps,
            wall_s,
            particle_steps_per_s: particles as f64 * opts.steps as f64 / wall_s,
            substeps_per_frame: sub,
            passes_per_frame: sub,
            real_time_factor: sim_s / wall_s,
            buffer_bytes: bytes,
            bytes_per_particle: bytes as f64 / particles as f64,
            peak_rss_bytes: peak_rss_bytes(),
            contacts: settled.contacts,
            cpu_s,
            neighbour_builds: None,
        },
    })
}
