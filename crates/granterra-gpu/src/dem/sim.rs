//! One patch simulation on the GPU: every buffer allocated at creation, frames encoded into one
//! compute pass, statistics returned through a ring of mapped staging buffers.

use std::sync::Arc;
use std::sync::atomic::{AtomicU8, Ordering};

use bytemuck::Pod;
use glam::{Mat3, Vec3, Vec4};
use granterra_core::granular::backend::{BodyInit, BodyState, UploadChunk};
use granterra_core::granular::grid::GridParams;
use granterra_core::granular::material::ContactParams;
use granterra_core::granular::sim::{FrameStats, SimConfig};
use granterra_core::granular::state::{
    BodyKind, GRANULE_PARTICLES, HISTORY_SLOTS, NO_PARTNER, State,
};
use granterra_core::granular::{Bedrock, FRAME_DT, GranularError};

use super::DemError;
use super::layout::*;
use super::pipelines::DemPipelines;
use crate::GpuContext;

/// Staging buffers of the statistics ring.
pub const STATS_RING: usize = 3;
/// Largest grid (cells) a simulation accepts, as the CPU stepper.
pub const MAX_CELLS: usize = 1 << 27;
/// Largest particle count a simulation accepts, as the CPU stepper.
pub const MAX_PARTICLES: usize = 1 << 24;

/// A buffer of a simulation, for tests and tools that read or write raw contents.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum DemBuffer {
    /// [`ParticleStatic`] per particle.
    ParticleStatic,
    /// `vec4<f32>` position per particle (`w` body id).
    Positions,
    /// `(cell, rank)` per particle.
    CellRank,
    /// Sorted particle index per entry.
    SortedIndex,
    /// [`SortedParticle`] per entry.
    Sorted,
    /// [`ForceTorque`] per particle.
    ParticleForce,
    /// [`HistorySlot`] x `HISTORY_SLOTS` per particle.
    History,
    /// Cell counts, then (after the scan) cell starts; cells + 1 entries.
    Cells,
    /// [`BodyStatic`] per body.
    BodyStatic,
    /// The current [`BodyDyn`] copy.
    BodyDyn,
    /// [`ForceTorque`] per body.
    BodyForce,
    /// Rest time per body.
    RestTime,
    /// The control block (`CTRL_WORDS` u32).
    Control,
    /// The statistics block ([`DemStats`]).
    Stats,
}

/// One stage, for [`GpuDemSim::run_stage`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Stage {
    /// `grid_clear`.
    GridClear,
    /// `grid_count`.
    GridCount,
    /// `prefix_scan` (all levels).
    PrefixScan,
    /// `grid_scatter` and `grid_cell_sort`.
    GridScatter,
    /// `grid_reorder`.
    GridReorder,
    /// `contact_forces`.
    ContactForces,
    /// `body_reduce` and `body_reduce_object`.
    BodyReduce,
    /// `integrate` (swaps the body copies).
    Integrate,
    /// `particle_update`.
    ParticleUpdate,
    /// `rest_detect` and `rest_finish`.
    RestDetect,
}

/// GPU memory of a simulation, bytes, by part.
#[derive(Debug, Clone, Copy, Default, PartialEq, serde::Serialize)]
pub struct GpuBytes {
    /// Per-particle state: static data and positions (capacity x 32; velocities are computed
    /// from the bodies, not stored) and the force buffer (capacity x 32 + one alignment), which
    /// also holds each particle's cell and rank and the sorted index between grid_count and
    /// grid_reorder.
    pub particle_state: u64,
    /// Per-particle grid scratch: the cell-ordered copy (capacity x 32).
    pub particle_grid: u64,
    /// Contact history (spring shear model only): capacity x `HISTORY_SLOTS` x 32.
    pub history: u64,
    /// Cells and scan levels.
    pub cells: u64,
    /// Bodies: static data, two dynamic copies, forces, rest timers, partial sums, object list.
    pub bodies: u64,
    /// Uniforms, control block, statistics and staging ring, bedrock samples.
    pub other: u64,
}

impl GpuBytes {
    /// All parts together.
    pub fn total(&self) -> u64 {
        self.particle_state
            + self.particle_grid
            + self.history
            + self.cells
            + self.bodies
            + self.other
    }
}

#[derive(Debug)]
struct StatsSlot {
    buffer: wgpu::Buffer,
    /// 0 free, 1 map pending, 2 mapped.
    state: Arc<AtomicU8>,
    frame: u64,
}

#[derive(Debug)]
struct Buffers {
    params: wgpu::Buffer,
    scan_uniform: wgpu::Buffer,
    particle_static: wgpu::Buffer,
    positions: wgpu::Buffer,
    sorted: wgpu::Buffer,
    particle_ft: wgpu::Buffer,
    history: wgpu::Buffer,
    cells: wgpu::Buffer,
    scan_scratch: wgpu::Buffer,
    body_static: wgpu::Buffer,
    body_dyn: [wgpu::Buffer; 2],
    body_ft: wgpu::Buffer,
    rest_time: wgpu::Buffer,
    partials: wgpu::Buffer,
    objects: wgpu::Buffer,
    bedrock: wgpu::Buffer,
    control: wgpu::Buffer,
    stats: wgpu::Buffer,
}

#[derive(Debug)]
struct BindGroups {
    clear: wgpu::BindGroup,
    count: wgpu::BindGroup,
    scan_blocks: Vec<wgpu::BindGroup>,
    scan_add: Vec<wgpu::BindGroup>,
    scatter: wgpu::BindGroup,
    cell_sort: wgpu::BindGroup,
    /// Indexed by the current body copy (velocities are computed from it).
    reorder: [wgpu::BindGroup; 2],
    contact: [wgpu::BindGroup; 2],
    body_reduce: [wgpu::BindGroup; 2],
    body_reduce_object: [wgpu::BindGroup; 2],
    /// Indexed by the copy read.
    integrate: [wgpu::BindGroup; 2],
    particle_update: [wgpu::BindGroup; 2],
    rest_detect: [wgpu::BindGroup; 2],
    rest_finish: wgpu::BindGroup,
}

/// One patch simulation on the GPU.
///
/// Buffers hold the capacity fixed at creation; [`GpuDemSim::upload`] appends bodies with
/// `queue.write_buffer`, [`GpuDemSim::step_frame`] encodes and submits one 20 ms frame without
/// waiting, and its statistics arrive one or two frames later.
#[derive(Debug)]
pub struct GpuDemSim {
    ctx: GpuContext,
    pipes: Arc<DemPipelines>,
    config: SimConfig,
    grid: GridParams,
    contact: ContactParams,
    params: SimParams,
    substeps: u32,
    particle_capacity: usize,
    body_capacity: usize,
    object_capacity: usize,
    bedrock_samples: usize,
    scan_levels: Vec<u32>,
    max_wg: u32,
    buf: Buffers,
    bg: BindGroups,
    parity: usize,
    control: [u32; CTRL_WORDS],
    kinds: Vec<BodyKind>,
    frozen: Vec<bool>,
    objects: Vec<u32>,
    ring: Vec<StatsSlot>,
    latest: Option<(u64, DemStats)>,
    stats_skipped: u64,
    frame: u64,
    wake_frame: u64,
    // Frames begun since the last granule was uploaded (the settling drag's clock).
    settling_frame: u64,
    time: f64,
    fault: Option<GranularError>,
    clear_rest: bool,
    bytes: GpuBytes,
    aliases: GridAliases,
}

/// Where `cell_rank` and `sorted_index` live inside the force buffer.
#[derive(Debug, Clone, Copy)]
struct GridAliases {
    cell_rank_size: u64,
    sorted_index_offset: u64,
    sorted_index_size: u64,
}

fn dispatch_dims(workgroups: u32, max: u32) -> Result<[u32; 2], DemError> {
    if workgroups <= max {
        return Ok([workgroups, 1]);
    }
    let y = workgroups.div_ceil(max);
    if y > max {
        return Err(DemError::Limit {
            what: "workgroups of one dispatch".into(),
            limit: "max_compute_workgroups_per_dimension (squared, 2D dispatch)",
            requested: workgroups as u64,
            max: max as u64 * max as u64,
        });
    }
    Ok([max, y])
}

fn mat_cols(m: Mat3) -> [[f32; 4]; 3] {
    [
        m.x_axis.extend(0.0).to_array(),
        m.y_axis.extend(0.0).to_array(),
        m.z_axis.extend(0.0).to_array(),
    ]
}

impl GpuDemSim {
    /// A simulation with its own compiled stages; see [`GpuDemSim::with_pipelines`].
    pub fn new(ctx: &GpuContext, config: &SimConfig) -> Result<Self, DemError> {
        let pipes = Arc::new(DemPipelines::new(ctx)?);
        Self::with_pipelines(ctx, pipes, config)
    }

    /// Allocates every buffer for `config.particle_capacity` particles, `config.body_capacity`
    /// bodies and the grid over `config.bounds_min..bounds_max` (unit cells), with the
    /// material, bedrock and walls of `config`. Refuses a capacity over the adapter's limits
    /// (`max_storage_buffer_binding_size`, `max_buffer_size`,
    /// `max_compute_workgroups_per_dimension`), naming the limit; large sets use 2D dispatch.
    pub fn with_pipelines(
        ctx: &GpuContext,
        pipes: Arc<DemPipelines>,
        config: &SimConfig,
    ) -> Result<Self, DemError> {
        Self::with_limits(ctx, pipes, config, &ctx.device.limits())
    }

    /// As [`GpuDemSim::with_pipelines`], checking the capacity against `budget` where it is
    /// tighter than the device's limits (a memory budget per sim, or a test of the refusals
    /// on an adapter with large limits).
    pub fn with_limits(
        ctx: &GpuContext,
        pipes: Arc<DemPipelines>,
        config: &SimConfig,
        budget: &wgpu::Limits,
    ) -> Result<Self, DemError> {
        let config = config.clone();
        config.validate_numbers()?;
        let s = config.particle_scale_m;
        for (what, cap, max) in [
            ("particles", config.particle_capacity, MAX_PARTICLES),
            (
                "bodies",
                config.body_capacity,
                granterra_core::granular::state::MAX_BODIES,
            ),
        ] {
            if cap > max {
                return Err(GranularError::CapacityExceeded {
                    what,
                    capacity: max,
                    requested: cap,
                }
                .into());
            }
            if cap == 0 {
                return Err(GranularError::InvalidParameter {
                    field: format!("{what}_capacity"),
                    value: 0.0,
                    reason: "must be at least 1",
                }
                .into());
            }
        }
        let grid = GridParams::covering(config.bounds_min, config.bounds_max);
        let cells = grid.cell_count();
        if cells > MAX_CELLS {
            return Err(GranularError::InvalidParameter {
                field: "bounds_max".into(),
                value: cells as f32,
                reason: "the grid volume exceeds 2^27 cells",
            }
            .into());
        }
        let mut contact = config.material.contact_params(s);
        let dt = config.material.stable_dt(s, 0.5);
        let substeps = (FRAME_DT / dt).ceil().max(1.0) as u32;
        contact.dt = FRAME_DT / substeps as f32;
        let gravity = config.gravity_m_s2 / s;

        let mut limits = ctx.device.limits();
        limits.max_storage_buffer_binding_size = limits
            .max_storage_buffer_binding_size
            .min(budget.max_storage_buffer_binding_size);
        limits.max_buffer_size = limits.max_buffer_size.min(budget.max_buffer_size);
        limits.max_compute_workgroups_per_dimension = limits
            .max_compute_workgroups_per_dimension
            .min(budget.max_compute_workgroups_per_dimension);
        let max_wg = limits.max_compute_workgroups_per_dimension;
        let np = config.particle_capacity;
        let nb = config.body_capacity;
        let object_capacity = (np / (SMALL_BODY as usize + 1)).clamp(1, nb);
        let (bedrock_kind, bedrock_samples) = match &config.bedrock {
            Bedrock::None => (0, 1),
            Bedrock::Flat { .. } => (1, 1),
            Bedrock::Grid {
                width,
                depth,
                heights,
                ..
            } => {
                if *width < 2 || *depth < 2 || heights.len() != width * depth {
                    return Err(GranularError::InvalidParameter {
                        field: "bedrock".into(),
                        value: heights.len() as f32,
                        reason: "a bedrock grid needs at least 2 x 2 samples, width x depth of them",
                    }
                    .into());
                }
                (2, width * depth)
            }
        };

        // Scan levels: cells + 1 entries, then block sums until one block is left.
        let mut scan_levels = vec![(cells + 1) as u32];
        while *scan_levels.last().unwrap_or(&1) > SCAN_BLOCK {
            let n = scan_levels
                .last()
                .copied()
                .unwrap_or(1)
                .div_ceil(SCAN_BLOCK);
            scan_levels.push(n);
        }
        if scan_levels.len() > MAX_SCAN_LEVELS {
            return Err(DemError::Limit {
                what: "prefix scan levels".into(),
                limit: "MAX_SCAN_LEVELS",
                requested: scan_levels.len() as u64,
                max: MAX_SCAN_LEVELS as u64,
            });
        }
        let align = (limits.min_storage_buffer_offset_alignment as u64).max(4);
        // Region k (k >= 1) holds level k's entries; the region after the last holds one total.
        let mut regions = Vec::new();
        let mut off = 0u64;
        for &n in &scan_levels {
            let len = (n.div_ceil(SCAN_BLOCK) as u64).max(1) * 4;
            regions.push((off, len));
            off += len.div_ceil(align) * align;
        }
        let scratch_size = off.max(4);

        // Every storage buffer must fit the binding and buffer limits.
        let max_bind = limits.max_storage_buffer_binding_size;
        let max_buf = limits.max_buffer_size;
        let spring = contact.spring != 0;
        let hist_bytes = if spring {
            (np * HISTORY_SLOTS * HISTORY_SLOT_BYTES) as u64
        } else {
            HISTORY_SLOT_BYTES as u64
        };
        let sizes: [(&str, u64); 14] = [
            ("particle_static", np as u64 * 16),
            ("positions", np as u64 * 16),
            ("sorted", np as u64 * 32),
            // Also holds `cell_rank` (at 0) and `sorted_index` (at `sorted_index_offset`), which
            // live from grid_count to grid_reorder, before contact_forces writes the forces.
            ("particle_force", np as u64 * 32 + align),
            ("history", hist_bytes),
            ("cells", (cells as u64 + 1) * 4),
            ("scan_scratch", scratch_size),
            ("body_static", nb as u64 * 64),
            ("body_dyn", nb as u64 * 96),
            ("body_force", nb as u64 * 32),
            ("rest_time", nb as u64 * 4),
            ("partials", (nb as u64).div_ceil(WORKGROUP as u64) * 16),
            ("objects", object_capacity as u64 * 4),
            ("bedrock", bedrock_samples as u64 * 4),
        ];
        for (name, size) in sizes {
            if size > max_bind {
                return Err(DemError::Limit {
                    what: format!("buffer {name} ({np} particles, {nb} bodies, {cells} cells)"),
                    limit: "max_storage_buffer_binding_size",
                    requested: size,
                    max: max_bind,
                });
            }
            if size > max_buf {
                return Err(DemError::Limit {
                    what: format!("buffer {name} ({np} particles, {nb} bodies, {cells} cells)"),
                    limit: "max_buffer_size",
                    requested: size,
                    max: max_buf,
                });
            }
        }
        // The largest dispatches must fit 2D dispatch.
        dispatch_dims((np as u32).div_ceil(WORKGROUP), max_wg)?;
        dispatch_dims((cells as u32 + 1).div_ceil(WORKGROUP), max_wg)?;
        dispatch_dims((nb as u32).div_ceil(WORKGROUP), max_wg)?;
        dispatch_dims(object_capacity as u32, max_wg)?;

        ctx.check()?;
        let device = &ctx.device;
        use wgpu::BufferUsages as U;
        let storage = U::STORAGE | U::COPY_DST | U::COPY_SRC;
        let mk = |label: &str, size: u64, usage: U| {
            device.create_buffer(&wgpu::BufferDescriptor {
                label: Some(label),
                size: size.max(16).div_ceil(16) * 16,
                usage,
                mapped_at_creation: false,
            })
        };
        let sz = |name: &str| {
            sizes
                .iter()
                .find(|(n, _)| *n == name)
                .map(|(_, s)| *s)
                .unwrap_or(16)
        };
        let uniform_align = (limits.min_uniform_buffer_offset_alignment as u64).max(16);
        let buf = Buffers {
            params: mk(
                "dem params",
                std::mem::size_of::<SimParams>() as u64,
                U::UNIFORM | U::COPY_DST,
            ),
            scan_uniform: mk(
                "dem scan levels",
                uniform_align * MAX_SCAN_LEVELS as u64,
                U::UNIFORM | U::COPY_DST,
            ),
            particle_static: mk("dem particle_static", sz("particle_static"), storage),
            positions: mk("dem positions", sz("positions"), storage),
            sorted: mk("dem sorted", sz("sorted"), storage),
            particle_ft: mk("dem particle_force", sz("particle_force"), storage),
            history: mk("dem history", sz("history"), storage),
            cells: mk("dem cells", sz("cells"), storage),
            scan_scratch: mk("dem scan scratch", sz("scan_scratch"), storage),
            body_static: mk("dem body_static", sz("body_static"), storage),
            body_dyn: [
                mk("dem body_dyn 0", sz("body_dyn"), storage),
                mk("dem body_dyn 1", sz("body_dyn"), storage),
            ],
            body_ft: mk("dem body_force", sz("body_force"), storage),
            rest_time: mk("dem rest_time", sz("rest_time"), storage),
            partials: mk("dem partials", sz("partials"), storage),
            objects: mk("dem objects", sz("objects"), storage),
            bedrock: mk("dem bedrock", sz("bedrock"), storage),
            control: mk("dem control", CTRL_WORDS as u64 * 4, storage | U::INDIRECT),
            stats: mk("dem stats", std::mem::size_of::<DemStats>() as u64, storage),
        };
        let ring = (0..STATS_RING)
            .map(|_| StatsSlot {
                buffer: mk(
                    "dem stats staging",
                    std::mem::size_of::<DemStats>() as u64,
                    U::MAP_READ | U::COPY_DST,
                ),
                state: Arc::new(AtomicU8::new(0)),
                frame: 0,
            })
            .collect();

        // Static uniforms and initial contents.
        for (k, &n) in scan_levels.iter().enumerate() {
            let lvl = ScanLevel { n, _pad: [0; 3] };
            ctx.queue.write_buffer(
                &buf.scan_uniform,
                k as u64 * uniform_align,
                bytemuck::bytes_of(&lvl),
            );
        }
        match &config.bedrock {
            Bedrock::Grid { heights, .. } => {
                ctx.queue
                    .write_buffer(&buf.bedrock, 0, bytemuck::cast_slice(heights));
            }
            _ => ctx
                .queue
                .write_buffer(&buf.bedrock, 0, bytemuck::bytes_of(&0.0f32)),
        }
        let mut params = SimParams {
            grid_origin: grid.origin,
            inv_cell: 1.0 / grid.cell_size,
            grid_dims: grid.dims,
            cell_count: cells as u32,
            radius: contact.radius,
            k_r: contact.k_r,
            k_d: contact.k_d,
            k_t: contact.k_t,
            k_s: contact.k_s,
            mu: contact.mu,
            spring: contact.spring,
            dt: contact.dt,
            gravity: gravity.to_array(),
            n_particles: 0,
            n_bodies: 0,
            n_objects: 0,
            bedrock_kind,
            bedrock_width: 0,
            bedrock_height: 0.0,
            bedrock_origin_x: 0.0,
            bedrock_origin_z: 0.0,
            bedrock_cell: 1.0,
            bedrock_depth: 0,
            walls: config.walls.is_some() as u32,
            frame_dt: FRAME_DT,
            rest_limit: {
                let v = config.material.rest_speed_sim(s);
                0.5 * v * v
            },
            walls_min: config.walls.map(|w| w.min).unwrap_or([0.0; 2]),
            walls_max: config.walls.map(|w| w.max).unwrap_or([0.0; 2]),
            rest_time_s: config.material.rest_time_s,
            n_partials: 0,
            mu_roll: contact.mu_roll,
            k_roll: contact.k_roll,
            drag: 1.0,
            mu_bed: contact.mu_bed,
            mu_roll_bed: contact.mu_roll_bed,
            mu_wall: contact.mu_wall,
        };
        match &config.bedrock {
            Bedrock::None => {}
            Bedrock::Flat { height } => params.bedrock_height = *height,
            Bedrock::Grid {
                origin,
                cell,
                width,
                depth,
                ..
            } => {
                params.bedrock_origin_x = origin[0];
                params.bedrock_origin_z = origin[1];
                params.bedrock_cell = *cell;
                params.bedrock_width = *width as u32;
                params.bedrock_depth = *depth as u32;
            }
        }

        let aliases = GridAliases {
            cell_rank_size: np as u64 * 8,
            sorted_index_offset: (np as u64 * 8).div_ceil(align) * align,
            sorted_index_size: np as u64 * 4,
        };
        let bg = Self::bind_groups(
            ctx,
            &pipes,
            &buf,
            &scan_levels,
            &regions,
            uniform_align,
            aliases,
        );
        let np64 = np as u64;
        let bytes = GpuBytes {
            particle_state: np64 * (16 + 16) + sz("particle_force"),
            particle_grid: np64 * 32,
            history: if spring { hist_bytes } else { 0 },
            cells: (cells as u64 + 1) * 4 + scratch_size,
            bodies: nb as u64 * (64 + 96 * 2 + 32 + 4) + sz("partials") + sz("objects"),
            other: std::mem::size_of::<SimParams>() as u64
                + uniform_align * MAX_SCAN_LEVELS as u64
                + CTRL_WORDS as u64 * 4
                + 32 * (1 + STATS_RING as u64)
                + sz("bedrock"),
        };
        let mut control = [0u32; CTRL_WORDS];
        control[CTRL_FAULT] = NO_PARTNER;
        let mut sim = Self {
            ctx: ctx.clone(),
            pipes,
            config,
            grid,
            contact,
            params,
            substeps,
            particle_capacity: np,
            body_capacity: nb,
            object_capacity,
            bedrock_samples,
            scan_levels,
            max_wg,
            buf,
            bg,
            parity: 0,
            control,
            kinds: Vec::with_capacity(nb),
            frozen: Vec::with_capacity(nb),
            objects: Vec::new(),
            ring,
            latest: None,
            stats_skipped: 0,
            frame: 0,
            wake_frame: 0,
            settling_frame: 0,
            time: 0.0,
            fault: None,
            clear_rest: false,
            bytes,
            aliases,
        };
        sim.write_params()?;
        ctx.queue
            .write_buffer(&sim.buf.control, 0, bytemuck::cast_slice(&sim.control));
        ctx.check()?;
        Ok(sim)
    }

    fn bind_groups(
        ctx: &GpuContext,
        p: &DemPipelines,
        b: &Buffers,
        levels: &[u32],
        regions: &[(u64, u64)],
        uniform_align: u64,
        aliases: GridAliases,
    ) -> BindGroups {
        let device = &ctx.device;
        fn whole(buf: &wgpu::Buffer) -> wgpu::BindingResource<'_> {
            buf.as_entire_binding()
        }
        fn part(buf: &wgpu::Buffer, off: u64, size: u64) -> wgpu::BindingResource<'_> {
            wgpu::BindingResource::Buffer(wgpu::BufferBinding {
                buffer: buf,
                offset: off,
                size: std::num::NonZeroU64::new(size),
            })
        }
        let make = |pipe: &wgpu::ComputePipeline,
                    label: &str,
                    entries: &[(u32, wgpu::BindingResource<'_>)]| {
            let entries: Vec<wgpu::BindGroupEntry<'_>> = entries
                .iter()
                .map(|(binding, resource)| wgpu::BindGroupEntry {
                    binding: *binding,
                    resource: resource.clone(),
                })
                .collect();
            device.create_bind_group(&wgpu::BindGroupDescriptor {
                label: Some(label),
                layout: &pipe.get_bind_group_layout(0),
                entries: &entries,
            })
        };
        let level_uniform = |k: usize| part(&b.scan_uniform, k as u64 * uniform_align, 16);
        let level_data = |k: usize| {
            if k == 0 {
                whole(&b.cells)
            } else {
                let (off, _) = regions[k - 1];
                part(&b.scan_scratch, off, levels[k] as u64 * 4)
            }
        };
        let level_sums = |k: usize| {
            let (off, len) = regions[k];
            part(&b.scan_scratch, off, len)
        };
        let scan_blocks = (0..levels.len())
            .map(|k| {
                make(
                    &p.scan_blocks,
                    "dem scan_blocks",
                    &[
                        (0, level_uniform(k)),
                        (1, level_data(k)),
                        (2, level_sums(k)),
                    ],
                )
            })
            .collect();
        let scan_add = (0..levels.len())
            .map(|k| {
                make(
                    &p.scan_add,
                    "dem scan_add",
                    &[
                        (0, level_uniform(k)),
                        (1, level_data(k)),
                        (2, level_sums(k)),
                    ],
                )
            })
            .collect();
        let u = || whole(&b.params);
        let both = |f: &dyn Fn(usize) -> wgpu::BindGroup| [f(0), f(1)];
        BindGroups {
            clear: make(
                &p.grid_clear,
                "dem grid_clear",
                &[(0, u()), (1, whole(&b.cells))],
            ),
            count: make(
                &p.grid_count,
                "dem grid_count",
                &[
                    (0, u()),
                    (1, whole(&b.positions)),
                    (2, part(&b.particle_ft, 0, aliases.cell_rank_size)),
                    (3, whole(&b.cells)),
                ],
            ),
            scan_blocks,
            scan_add,
            scatter: make(
                &p.grid_scatter,
                "dem grid_scatter",
                &[
                    (0, u()),
                    (1, part(&b.particle_ft, 0, aliases.cell_rank_size)),
                    (2, whole(&b.cells)),
                    (
                        3,
                        part(
                            &b.particle_ft,
                            aliases.sorted_index_offset,
                            aliases.sorted_index_size,
                        ),
                    ),
                ],
            ),
            cell_sort: make(
                &p.grid_cell_sort,
                "dem grid_cell_sort",
                &[
                    (0, u()),
                    (2, whole(&b.cells)),
                    (
                        3,
                        part(
                            &b.particle_ft,
                            aliases.sorted_index_offset,
                            aliases.sorted_index_size,
                        ),
                    ),
                ],
            ),
            reorder: both(&|c| {
                make(
                    &p.grid_reorder,
                    "dem grid_reorder",
                    &[
                        (0, u()),
                        (
                            1,
                            part(
                                &b.particle_ft,
                                aliases.sorted_index_offset,
                                aliases.sorted_index_size,
                            ),
                        ),
                        (2, whole(&b.positions)),
                        (3, whole(&b.particle_static)),
                        (4, whole(&b.sorted)),
                        (5, whole(&b.body_dyn[c])),
                    ],
                )
            }),
            contact: both(&|c| {
                make(
                    &p.contact_forces,
                    "dem contact_forces",
                    &[
                        (0, u()),
                        (1, whole(&b.cells)),
                        (2, whole(&b.sorted)),
                        (3, whole(&b.body_dyn[c])),
                        (4, whole(&b.particle_ft)),
                        (5, whole(&b.history)),
                        (6, whole(&b.bedrock)),
                        (7, whole(&b.body_static)),
                    ],
                )
            }),
            body_reduce: both(&|c| {
                make(
                    &p.body_reduce,
                    "dem body_reduce",
                    &[
                        (0, u()),
                        (1, whole(&b.body_static)),
                        (2, whole(&b.body_dyn[c])),
                        (3, whole(&b.positions)),
                        (4, whole(&b.particle_ft)),
                        (5, whole(&b.body_ft)),
                    ],
                )
            }),
            body_reduce_object: both(&|c| {
                make(
                    &p.body_reduce_object,
                    "dem body_reduce_object",
                    &[
                        (0, u()),
                        (1, whole(&b.body_static)),
                        (2, whole(&b.body_dyn[c])),
                        (3, whole(&b.positions)),
                        (4, whole(&b.particle_ft)),
                        (5, whole(&b.body_ft)),
                        (6, whole(&b.objects)),
                    ],
                )
            }),
            integrate: both(&|c| {
                make(
                    &p.integrate,
                    "dem integrate",
                    &[
                        (0, u()),
                        (1, whole(&b.body_ft)),
                        (2, whole(&b.body_static)),
                        (3, whole(&b.body_dyn[c])),
                        (4, whole(&b.body_dyn[1 - c])),
                        (5, whole(&b.control)),
                    ],
                )
            }),
            particle_update: both(&|c| {
                make(
                    &p.particle_update,
                    "dem particle_update",
                    &[
                        (0, u()),
                        (1, whole(&b.particle_static)),
                        (2, whole(&b.body_dyn[c])),
                        (3, whole(&b.positions)),
                    ],
                )
            }),
            rest_detect: both(&|c| {
                make(
                    &p.rest_detect,
                    "dem rest_detect",
                    &[
                        (0, u()),
                        (1, whole(&b.body_static)),
                        (2, whole(&b.body_dyn[c])),
                        (3, whole(&b.rest_time)),
                        (4, whole(&b.body_ft)),
                        (5, whole(&b.partials)),
                    ],
                )
            }),
            rest_finish: make(
                &p.rest_finish,
                "dem rest_finish",
                &[
                    (0, u()),
                    (5, whole(&b.partials)),
                    (6, whole(&b.control)),
                    (7, whole(&b.stats)),
                ],
            ),
        }
    }

    fn write_params(&mut self) -> Result<(), DemError> {
        let wg = |n: u32| n.div_ceil(WORKGROUP);
        let np = self.params.n_particles;
        let nb = self.params.n_bodies;
        self.params.n_partials = wg(nb);
        let mut slots = [[0u32; 2]; SLOTS];
        slots[SLOT_PARTICLES] = dispatch_dims(wg(np), self.max_wg)?;
        slots[SLOT_CELLS] = dispatch_dims(wg(self.params.cell_count + 1), self.max_wg)?;
        slots[SLOT_BODIES] = dispatch_dims(wg(nb), self.max_wg)?;
        slots[SLOT_OBJECTS] = dispatch_dims(self.params.n_objects, self.max_wg)?;
        for (k, &n) in self.scan_levels.iter().enumerate() {
            slots[SLOT_SCAN0 + k] = dispatch_dims(n.div_ceil(SCAN_BLOCK), self.max_wg)?;
        }
        for (s, d) in slots.iter().enumerate() {
            for (base, _) in [(0usize, ()), (CTRL_TEMPLATE, ())] {
                self.control[base + s * 3] = d[0];
                self.control[base + s * 3 + 1] = d[1];
                self.control[base + s * 3 + 2] = 1;
            }
        }
        self.ctx
            .queue
            .write_buffer(&self.buf.params, 0, bytemuck::bytes_of(&self.params));
        Ok(())
    }

    /// Restarts stepping on the GPU: dispatch arguments from their templates, state "stepping"
    /// (the fault word is left alone), rest timers cleared at the next frame.
    fn write_control_stepping(&mut self) {
        self.control[CTRL_STATE] = STATE_STEPPING;
        self.ctx.queue.write_buffer(
            &self.buf.control,
            0,
            bytemuck::cast_slice(&self.control[..=CTRL_STATE]),
        );
        self.clear_rest = true;
        self.wake_frame = self.frame;
    }

    /// Appends a chunk of bodies (sim units; objects' velocities in m/s, divided by the particle
    /// scale), refusing the whole chunk beyond capacity. Wakes the patch.
    pub fn upload(&mut self, chunk: &UploadChunk) -> Result<(), DemError> {
        if let Some(f) = &self.fault {
            return Err(GranularError::Faulted(Box::new(f.clone())).into());
        }
        let nb0 = self.params.n_bodies as usize;
        let np0 = self.params.n_particles as usize;
        let np_chunk: usize = chunk
            .bodies
            .iter()
            .map(|b| match b {
                BodyInit::Granule { .. } => GRANULE_PARTICLES,
                BodyInit::Object { offsets, .. } => offsets.len(),
            })
            .sum();
        if nb0 + chunk.bodies.len() > self.body_capacity {
            return Err(GranularError::CapacityExceeded {
                what: "bodies",
                capacity: self.body_capacity,
                requested: nb0 + chunk.bodies.len(),
            }
            .into());
        }
        if np0 + np_chunk > self.particle_capacity {
            return Err(GranularError::CapacityExceeded {
                what: "particles",
                capacity: self.particle_capacity,
                requested: np0 + np_chunk,
            }
            .into());
        }
        let new_objects = chunk
            .bodies
            .iter()
            .filter(|b| matches!(b, BodyInit::Object { offsets, .. } if offsets.len() > SMALL_BODY as usize))
            .count();
        if self.objects.len() + new_objects > self.object_capacity {
            return Err(GranularError::CapacityExceeded {
                what: "objects",
                capacity: self.object_capacity,
                requested: self.objects.len() + new_objects,
            }
            .into());
        }
        // Build the bodies exactly as the CPU stepper does, then pack them.
        let s = self.config.particle_scale_m;
        let mut st = State::with_capacity(chunk.bodies.len(), np_chunk)?;
        let mut substeps = self.substeps;
        for b in &chunk.bodies {
            match b {
                BodyInit::Granule {
                    position,
                    orientation,
                    velocity,
                    frozen,
                } => {
                    st.add_granule(*position, *orientation, *velocity, Vec3::ZERO, *frozen)?;
                }
                BodyInit::Object {
                    offsets,
                    mass,
                    inertia,
                    position,
                    orientation,
                    velocity_m_s,
                    angular_velocity,
                } => {
                    st.add_body(
                        BodyKind::Object,
                        offsets,
                        *mass,
                        *inertia,
                        *position,
                        *orientation,
                        *velocity_m_s / s,
                        *angular_velocity,
                        false,
                    )?;
                    let m_p = mass / offsets.len() as f32;
                    if m_p < 1.0 {
                        let dt = self.config.material.stable_dt(s, 0.5 * m_p);
                        substeps = substeps.max((FRAME_DT / dt).ceil().max(1.0) as u32);
                    }
                }
            }
        }
        let b = &st.bodies;
        let p = &st.particles;
        let bs: Vec<BodyStatic> = (0..b.len())
            .map(|k| BodyStatic {
                inv_inertia: mat_cols(b.inv_inertia[k]),
                mass: b.mass[k],
                inv_mass: b.inv_mass[k],
                first: b.first_particle[k] + np0 as u32,
                count: b.particle_count[k],
            })
            .collect();
        let bd: Vec<BodyDyn> = (0..b.len())
            .map(|k| BodyDyn {
                pos: b.position[k].extend(0.0).to_array(),
                q: b.orientation[k].to_array(),
                momentum: b.momentum[k].extend(0.0).to_array(),
                ang_mom: b.angular_momentum[k].extend(0.0).to_array(),
                vel: b.velocity[k].extend(0.0).to_array(),
                omega: b.omega[k].extend(0.0).to_array(),
            })
            .collect();
        let ps: Vec<ParticleStatic> = (0..p.len())
            .map(|k| ParticleStatic {
                offset: p.offset[k].to_array(),
                body: p.body[k] + nb0 as u32,
            })
            .collect();
        let pos: Vec<Vec4> = (0..p.len())
            .map(|k| {
                p.position[k]
                    .truncate()
                    .extend((p.body[k] + nb0 as u32) as f32)
            })
            .collect();
        let q = &self.ctx.queue;
        q.write_buffer(
            &self.buf.body_static,
            (nb0 * 64) as u64,
            bytemuck::cast_slice(&bs),
        );
        q.write_buffer(
            &self.buf.body_dyn[self.parity],
            (nb0 * 96) as u64,
            bytemuck::cast_slice(&bd),
        );
        if !ps.is_empty() {
            q.write_buffer(
                &self.buf.particle_static,
                (np0 * 16) as u64,
                bytemuck::cast_slice(&ps),
            );
            q.write_buffer(
                &self.buf.positions,
                (np0 * 16) as u64,
                bytemuck::cast_slice(&pos),
            );
            if self.contact.spring != 0 {
                let empty = vec![HistorySlot::EMPTY; p.len() * HISTORY_SLOTS];
                q.write_buffer(
                    &self.buf.history,
                    (np0 * HISTORY_SLOTS * HISTORY_SLOT_BYTES) as u64,
                    bytemuck::cast_slice(&empty),
                );
            }
        }
        for k in 0..b.len() {
            self.kinds.push(b.kind[k]);
            self.frozen.push(b.frozen[k]);
            if b.particle_count[k] > SMALL_BODY {
                self.objects.push((nb0 + k) as u32);
            }
        }
        if new_objects > 0 {
            q.write_buffer(&self.buf.objects, 0, bytemuck::cast_slice(&self.objects));
        }
        self.substeps = substeps;
        self.contact.dt = FRAME_DT / substeps as f32;
        self.params.dt = self.contact.dt;
        self.params.n_bodies = (nb0 + b.len()) as u32;
        self.params.n_particles = (np0 + p.len()) as u32;
        self.params.n_objects = self.objects.len() as u32;
        if chunk
            .bodies
            .iter()
            .any(|b| matches!(b, BodyInit::Granule { .. }))
        {
            self.settling_frame = 0;
        }
        self.write_params()?;
        self.write_control_stepping();
        self.ctx.check()?;
        Ok(())
    }

    /// Empties the simulation in place (no bodies, frame 0, no fault) for its next patch; waits
    /// for the queue so no statistics of the old patch arrive later. No buffer is created.
    pub fn reset(&mut self) -> Result<(), DemError> {
        self.ctx.wait_idle()?;
        self.collect_stats();
        self.params.n_particles = 0;
        self.params.n_bodies = 0;
        self.params.n_objects = 0;
        self.kinds.clear();
        self.frozen.clear();
        self.objects.clear();
        self.latest = None;
        self.fault = None;
        self.frame = 0;
        self.wake_frame = 0;
        self.settling_frame = 0;
        self.params.drag = 1.0;
        self.time = 0.0;
        self.parity = 0;
        let mut contact = self
            .config
            .material
            .contact_params(self.config.particle_scale_m);
        let dt = self
            .config
            .material
            .stable_dt(self.config.particle_scale_m, 0.5);
        self.substeps = (FRAME_DT / dt).ceil().max(1.0) as u32;
        contact.dt = FRAME_DT / self.substeps as f32;
        self.contact = contact;
        self.params.dt = contact.dt;
        self.write_params()?;
        self.control[CTRL_STATE] = STATE_STEPPING;
        self.control[CTRL_FAULT] = NO_PARTNER;
        self.control[CTRL_FRAME] = 0;
        self.ctx
            .queue
            .write_buffer(&self.buf.control, 0, bytemuck::cast_slice(&self.control));
        self.clear_rest = true;
        self.ctx.check()?;
        Ok(())
    }

    /// Replaces the walls (as `GranularSim::set_walls`, e.g. a container lifted in a
    /// laboratory set-up); wakes the patch.
    pub fn set_walls(
        &mut self,
        walls: Option<granterra_core::granular::Walls>,
    ) -> Result<(), DemError> {
        if let Some(w) = &walls {
            if !(w.min.iter().chain(&w.max).all(|v| v.is_finite())) {
                return Err(GranularError::InvalidParameter {
                    field: "walls".into(),
                    value: f32::NAN,
                    reason: "must be finite",
                }
                .into());
            }
        }
        self.config.walls = walls;
        self.params.walls = walls.is_some() as u32;
        self.params.walls_min = walls.map(|w| w.min).unwrap_or([0.0; 2]);
        self.params.walls_max = walls.map(|w| w.max).unwrap_or([0.0; 2]);
        self.write_params()?;
        self.wake()
    }

    /// Wakes a patch at rest: stepping resumes from the stored state, rest timers restart.
    pub fn wake(&mut self) -> Result<(), DemError> {
        if let Some(f) = &self.fault {
            return Err(GranularError::Faulted(Box::new(f.clone())).into());
        }
        self.write_control_stepping();
        Ok(())
    }

    /// Removes body `body` and its particles (an object leaving the patch), as the CPU
    /// stepper's `State::remove_body` does: the bodies after it move down one id and their
    /// particles down by the removed count, contact histories follow
    /// (`state::renumber_partner`; slots of removed partners dropped, the rest kept in order and
    /// compact), and the patch wakes (rest times are cleared at the next frame). Waits for the
    /// queue and reads the bodies, particles and histories back: a rare event's cost, never a
    /// frame's. Returns the removed body's first particle and particle count.
    pub fn remove_body(&mut self, body: u32) -> Result<(usize, usize), DemError> {
        if let Some(f) = &self.fault {
            return Err(GranularError::Faulted(Box::new(f.clone())).into());
        }
        let k = body as usize;
        if k >= self.params.n_bodies as usize {
            return Err(GranularError::NoSuchBody(body).into());
        }
        self.ctx.wait_idle()?;
        self.collect_stats();
        let mut bs: Vec<BodyStatic> = self.read_buffer(DemBuffer::BodyStatic)?;
        let mut bd: Vec<BodyDyn> = self.read_buffer(DemBuffer::BodyDyn)?;
        let mut ps: Vec<ParticleStatic> = self.read_buffer(DemBuffer::ParticleStatic)?;
        let mut pos: Vec<Vec4> = self.read_buffer(DemBuffer::Positions)?;
        let spring = self.contact.spring != 0;
        let mut hist: Vec<HistorySlot> = if spring {
            self.read_buffer(DemBuffer::History)?
        } else {
            Vec::new()
        };
        let (first, count) = (bs[k].first as usize, bs[k].count as usize);
        bs.remove(k);
        bd.remove(k);
        for b in &mut bs[k..] {
            b.first -= count as u32;
        }
        ps.drain(first..first + count);
        pos.drain(first..first + count);
        for (p, x) in ps.iter_mut().zip(&mut pos) {
            if p.body > body {
                p.body -= 1;
                x.w = p.body as f32;
            }
        }
        if spring {
            let mut h = HistorySlot::to_history(&hist);
            h.drain_particles(first, count);
            h.renumber(first as u32, (first + count) as u32);
            hist = HistorySlot::from_history(&h);
        }
        self.kinds.remove(k);
        self.frozen.remove(k);
        self.objects.retain(|&o| o != body);
        for o in &mut self.objects {
            if *o > body {
                *o -= 1;
            }
        }
        // The used sizes follow the counts: shrink them first, then write what is left.
        self.params.n_bodies -= 1;
        self.params.n_particles -= count as u32;
        self.params.n_objects = self.objects.len() as u32;
        self.write_buffer(DemBuffer::BodyStatic, &bs)?;
        self.write_buffer(DemBuffer::BodyDyn, &bd)?;
        self.write_buffer(DemBuffer::ParticleStatic, &ps)?;
        self.write_buffer(DemBuffer::Positions, &pos)?;
        if spring {
            self.write_buffer(DemBuffer::History, &hist)?;
        }
        if !self.objects.is_empty() {
            self.ctx
                .queue
                .write_buffer(&self.buf.objects, 0, bytemuck::cast_slice(&self.objects));
        }
        self.write_params()?;
        self.write_control_stepping();
        self.ctx.check()?;
        Ok((first, count))
    }

    fn dispatch_slot(
        &self,
        pass: &mut wgpu::ComputePass<'_>,
        pipe: &wgpu::ComputePipeline,
        bg: &wgpu::BindGroup,
        slot: usize,
    ) {
        pass.set_pipeline(pipe);
        pass.set_bind_group(0, bg, &[]);
        pass.dispatch_workgroups_indirect(&self.buf.control, (slot * 12) as u64);
    }

    fn dispatch_direct(
        &self,
        pass: &mut wgpu::ComputePass<'_>,
        pipe: &wgpu::ComputePipeline,
        bg: &wgpu::BindGroup,
        workgroups: u32,
    ) {
        if workgroups == 0 {
            return;
        }
        // Sizes were checked against the limit at creation and upload.
        let [x, y] =
            dispatch_dims(workgroups, self.max_wg).unwrap_or([workgroups.min(self.max_wg), 1]);
        pass.set_pipeline(pipe);
        pass.set_bind_group(0, bg, &[]);
        pass.dispatch_workgroups(x, y, 1);
    }

    fn encode_stage(&mut self, pass: &mut wgpu::ComputePass<'_>, stage: Stage) {
        let p = self.pipes.clone();
        let c = self.parity;
        match stage {
            Stage::GridClear => self.dispatch_slot(pass, &p.grid_clear, &self.bg.clear, SLOT_CELLS),
            Stage::GridCount => {
                self.dispatch_slot(pass, &p.grid_count, &self.bg.count, SLOT_PARTICLES)
            }
            Stage::PrefixScan => {
                let l = self.scan_levels.len();
                for k in 0..l {
                    self.dispatch_slot(
                        pass,
                        &p.scan_blocks,
                        &self.bg.scan_blocks[k],
                        SLOT_SCAN0 + k,
                    );
                }
                for k in (0..l.saturating_sub(1)).rev() {
                    self.dispatch_slot(pass, &p.scan_add, &self.bg.scan_add[k], SLOT_SCAN0 + k);
                }
            }
            Stage::GridScatter => {
                self.dispatch_slot(pass, &p.grid_scatter, &self.bg.scatter, SLOT_PARTICLES);
                self.dispatch_slot(pass, &p.grid_cell_sort, &self.bg.cell_sort, SLOT_CELLS);
            }
            Stage::GridReorder => {
                self.dispatch_slot(pass, &p.grid_reorder, &self.bg.reorder[c], SLOT_PARTICLES)
            }
            Stage::ContactForces => {
                self.dispatch_slot(pass, &p.contact_forces, &self.bg.contact[c], SLOT_PARTICLES)
            }
            Stage::BodyReduce => {
                self.dispatch_slot(pass, &p.body_reduce, &self.bg.body_reduce[c], SLOT_BODIES);
                if !self.objects.is_empty() {
                    self.dispatch_slot(
                        pass,
                        &p.body_reduce_object,
                        &self.bg.body_reduce_object[c],
                        SLOT_OBJECTS,
                    );
                }
            }
            Stage::Integrate => {
                let wg = self.params.n_bodies.div_ceil(WORKGROUP);
                self.dispatch_direct(pass, &p.integrate, &self.bg.integrate[c], wg);
                self.parity = 1 - c;
            }
            Stage::ParticleUpdate => self.dispatch_slot(
                pass,
                &p.particle_update,
                &self.bg.particle_update[c],
                SLOT_PARTICLES,
            ),
            Stage::RestDetect => {
                let wg = self.params.n_bodies.div_ceil(WORKGROUP);
                self.dispatch_direct(pass, &p.rest_detect, &self.bg.rest_detect[c], wg);
                pass.set_pipeline(&p.rest_finish);
                pass.set_bind_group(0, &self.bg.rest_finish, &[]);
                pass.dispatch_workgroups(1, 1, 1);
            }
        }
    }

    /// The stages of one substep, in order.
    pub const SUBSTEP: [Stage; 9] = [
        Stage::GridClear,
        Stage::GridCount,
        Stage::PrefixScan,
        Stage::GridScatter,
        Stage::GridReorder,
        Stage::ContactForces,
        Stage::BodyReduce,
        Stage::Integrate,
        Stage::ParticleUpdate,
    ];

    fn encode_substeps(&mut self, pass: &mut wgpu::ComputePass<'_>, n: u32) {
        for _ in 0..n {
            for stage in Self::SUBSTEP {
                self.encode_stage(pass, stage);
            }
        }
    }

    /// Whether the latest statistics (from a frame after the last wake) say the patch does not
    /// step (at rest or faulted).
    fn known_idle(&self) -> bool {
        matches!(self.latest, Some((f, s)) if f > self.wake_frame && s.state != STATE_STEPPING)
    }

    /// Encodes one frame into `encoder` (one compute pass) and the copy of its statistics into
    /// a free staging slot; returns that slot (none free: the frame's statistics are skipped).
    /// Call [`GpuDemSim::after_submit`] with it once the encoder is submitted.
    pub fn encode_frame(&mut self, encoder: &mut wgpu::CommandEncoder) -> Option<usize> {
        self.frame += 1;
        self.settling_frame += 1;
        self.time += FRAME_DT as f64;
        // The settling drag of this frame, as the CPU stepper computes it (a uniform write
        // only when it changes: never while the drag is off).
        let drag = self.config.material.settling.factor(
            self.settling_frame,
            self.params.dt,
            self.config.particle_scale_m,
        );
        if drag.to_bits() != self.params.drag.to_bits() {
            self.params.drag = drag;
            self.ctx
                .queue
                .write_buffer(&self.buf.params, 0, bytemuck::bytes_of(&self.params));
        }
        if self.params.n_bodies == 0 {
            return None;
        }
        if self.clear_rest {
            encoder.clear_buffer(&self.buf.rest_time, 0, None);
            self.clear_rest = false;
        }
        let step = !self.known_idle() && self.fault.is_none();
        {
            let mut pass = encoder.begin_compute_pass(&wgpu::ComputePassDescriptor {
                label: Some("dem frame"),
                timestamp_writes: None,
            });
            if step {
                self.encode_substeps(&mut pass, self.substeps);
            }
            self.encode_stage(&mut pass, Stage::RestDetect);
        }
        let slot = self
            .ring
            .iter()
            .position(|s| s.state.load(Ordering::Acquire) == 0);
        match slot {
            Some(k) => {
                encoder.copy_buffer_to_buffer(&self.buf.stats, 0, &self.ring[k].buffer, 0, 32);
                self.ring[k].frame = self.frame;
                self.ring[k].state.store(1, Ordering::Release);
            }
            None => self.stats_skipped += 1,
        }
        slot
    }

    /// Starts mapping the staging slot returned by [`GpuDemSim::encode_frame`] (after submit).
    pub fn after_submit(&mut self, slot: Option<usize>) {
        if let Some(k) = slot {
            let state = self.ring[k].state.clone();
            self.ring[k]
                .buffer
                .map_async(wgpu::MapMode::Read, .., move |r| {
                    // A failed map frees the slot; its statistics are lost, not the sim.
                    state.store(if r.is_ok() { 2 } else { 0 }, Ordering::Release);
                });
        }
    }

    /// Collects the statistics that have arrived (no waiting) and records a fault they report.
    pub fn collect_stats(&mut self) {
        for slot in &mut self.ring {
            if slot.state.load(Ordering::Acquire) != 2 {
                continue;
            }
            let s: DemStats = match slot.buffer.get_mapped_range(..) {
                Ok(view) => bytemuck::pod_read_unaligned(&view[..32]),
                Err(_) => DemStats::default(),
            };
            slot.buffer.unmap();
            slot.state.store(0, Ordering::Release);
            if self.latest.is_none_or(|(f, _)| slot.frame > f) {
                self.latest = Some((slot.frame, s));
            }
            if s.state == STATE_FAULTED && self.fault.is_none() {
                self.fault = Some(GranularError::NonFinite {
                    frame: slot.frame,
                    body: s.fault_body,
                });
            }
        }
    }

    fn frame_stats(&self, stepped: bool) -> FrameStats {
        let (f, s) = self.latest.unwrap_or_default();
        FrameStats {
            frame: self.frame,
            sim_time_s: self.time,
            substeps: if stepped { self.substeps } else { 0 },
            substeps_per_frame: self.substeps,
            passes: if stepped { self.substeps } else { 0 },
            particles: self.params.n_particles as usize,
            bodies: self.params.n_bodies as usize,
            kinetic_energy: s.kinetic_energy as f64,
            contacts: s.contacts as u64,
            history_overflow: s.overflow as u64,
            at_rest: s.state == STATE_AT_REST && f > self.wake_frame,
            came_to_rest: s.came_to_rest != 0 && f == self.frame,
        }
    }

    /// Advances one 20 ms frame: encodes, submits, and returns at once. Kinetic energy, rest
    /// and contact counts in the result are those of the newest frame whose statistics have
    /// arrived (usually one or two frames back; see [`GpuDemSim::sync`]). A fault found by
    /// the GPU is returned once it arrives, and every later call returns it as `Faulted`.
    pub fn step_frame(&mut self) -> Result<FrameStats, DemError> {
        if let Some(f) = &self.fault {
            return Err(GranularError::Faulted(Box::new(f.clone())).into());
        }
        self.ctx.check()?;
        let stepped = !self.known_idle() && self.params.n_bodies > 0;
        let mut encoder = self
            .ctx
            .device
            .create_command_encoder(&wgpu::CommandEncoderDescriptor {
                label: Some("dem frame"),
            });
        let slot = self.encode_frame(&mut encoder);
        self.ctx.queue.submit([encoder.finish()]);
        self.after_submit(slot);
        self.ctx
            .device
            .poll(wgpu::PollType::Poll)
            .map_err(crate::GpuError::from)?;
        self.finish_frame(stepped)
    }

    /// After submission (and a poll): collects statistics, reports a new fault or a device
    /// error, and builds the frame's statistics.
    pub fn finish_frame(&mut self, stepped: bool) -> Result<FrameStats, DemError> {
        self.collect_stats();
        self.ctx.check()?;
        if let Some(f) = &self.fault {
            return Err(f.clone().into());
        }
        Ok(self.frame_stats(stepped))
    }

    /// Whether the next frame will encode substeps (not known to be at rest or faulted).
    pub fn will_step(&self) -> bool {
        !self.known_idle() && self.params.n_bodies > 0 && self.fault.is_none()
    }

    /// Waits for the queue and collects every pending statistic, so [`GpuDemSim::stats`] is
    /// that of the last frame stepped. Blocking: for tests, tools and the end of a benchmark.
    pub fn sync(&mut self) -> Result<FrameStats, DemError> {
        self.ctx.wait_idle()?;
        self.collect_stats();
        if let Some(f) = &self.fault {
            return Err(f.clone().into());
        }
        Ok(self.frame_stats(false))
    }

    /// The newest statistics that have arrived, with the frame they belong to.
    pub fn latest_stats(&self) -> Option<(u64, DemStats)> {
        self.latest
    }

    /// Frames whose statistics were skipped because every staging slot was still in flight.
    pub fn stats_skipped(&self) -> u64 {
        self.stats_skipped
    }

    /// Encodes and submits `n` substeps without rest detection and ignoring rest (the patch
    /// is woken first); for benchmarks and tests. Does not wait.
    pub fn step_substeps(&mut self, n: u32) -> Result<(), DemError> {
        self.write_control_stepping();
        self.clear_rest = false;
        let mut encoder = self
            .ctx
            .device
            .create_command_encoder(&wgpu::CommandEncoderDescriptor {
                label: Some("dem substeps"),
            });
        {
            let mut pass = encoder.begin_compute_pass(&wgpu::ComputePassDescriptor {
                label: Some("dem substeps"),
                timestamp_writes: None,
            });
            if self.params.n_bodies > 0 {
                self.encode_substeps(&mut pass, n);
            }
        }
        self.ctx.queue.submit([encoder.finish()]);
        self.ctx.check()?;
        Ok(())
    }

    /// Encodes and submits one stage (for the stage-by-stage agreement tests). Does not wait.
    pub fn run_stage(&mut self, stage: Stage) -> Result<(), DemError> {
        let mut encoder = self
            .ctx
            .device
            .create_command_encoder(&wgpu::CommandEncoderDescriptor {
                label: Some("dem stage"),
            });
        {
            let mut pass = encoder.begin_compute_pass(&wgpu::ComputePassDescriptor {
                label: Some("dem stage"),
                timestamp_writes: None,
            });
            if self.params.n_bodies > 0 {
                self.encode_stage(&mut pass, stage);
            }
        }
        self.ctx.queue.submit([encoder.finish()]);
        self.ctx.check()?;
        Ok(())
    }

    /// The buffer, byte offset and used size of a [`DemBuffer`].
    fn buffer(&self, which: DemBuffer) -> (&wgpu::Buffer, u64, u64) {
        let (buf, size) = self.buffer_used(which);
        let offset = match which {
            DemBuffer::SortedIndex => self.aliases.sorted_index_offset,
            _ => 0,
        };
        (buf, offset, size)
    }

    fn buffer_used(&self, which: DemBuffer) -> (&wgpu::Buffer, u64) {
        let b = &self.buf;
        let np = self.params.n_particles as u64;
        let nb = self.params.n_bodies as u64;
        match which {
            DemBuffer::ParticleStatic => (&b.particle_static, np * 16),
            DemBuffer::Positions => (&b.positions, np * 16),
            DemBuffer::CellRank => (&b.particle_ft, np * 8),
            DemBuffer::SortedIndex => (&b.particle_ft, np * 4),
            DemBuffer::Sorted => (&b.sorted, np * 32),
            DemBuffer::ParticleForce => (&b.particle_ft, np * 32),
            DemBuffer::History => (
                &b.history,
                if self.contact.spring != 0 {
                    np * (HISTORY_SLOTS * HISTORY_SLOT_BYTES) as u64
                } else {
                    HISTORY_SLOT_BYTES as u64
                },
            ),
            DemBuffer::Cells => (&b.cells, (self.params.cell_count as u64 + 1) * 4),
            DemBuffer::BodyStatic => (&b.body_static, nb * 64),
            DemBuffer::BodyDyn => (&b.body_dyn[self.parity], nb * 96),
            DemBuffer::BodyForce => (&b.body_ft, nb * 32),
            DemBuffer::RestTime => (&b.rest_time, nb * 4),
            DemBuffer::Control => (&b.control, CTRL_WORDS as u64 * 4),
            DemBuffer::Stats => (&b.stats, 32),
        }
    }

    /// Reads the used part of a buffer back (blocking; a staging buffer is made for the call).
    pub fn read_buffer<T: Pod>(&self, which: DemBuffer) -> Result<Vec<T>, DemError> {
        let (src, offset, size) = self.buffer(which);
        let size = size.div_ceil(4) * 4;
        if size == 0 {
            return Ok(Vec::new());
        }
        let staging = self.ctx.device.create_buffer(&wgpu::BufferDescriptor {
            label: Some("dem readback"),
            size,
            usage: wgpu::BufferUsages::MAP_READ | wgpu::BufferUsages::COPY_DST,
            mapped_at_creation: false,
        });
        let mut encoder = self
            .ctx
            .device
            .create_command_encoder(&wgpu::CommandEncoderDescriptor {
                label: Some("dem readback"),
            });
        encoder.copy_buffer_to_buffer(src, offset, &staging, 0, size);
        let index = self.ctx.queue.submit([encoder.finish()]);
        let (tx, rx) = std::sync::mpsc::channel();
        staging.map_async(wgpu::MapMode::Read, .., move |r| {
            let _ = tx.send(r);
        });
        self.ctx
            .device
            .poll(wgpu::PollType::Wait {
                submission_index: Some(index),
                timeout: None,
            })
            .map_err(crate::GpuError::from)?;
        self.ctx.check()?;
        rx.recv()
            .map_err(|e| crate::GpuError::Readback(e.to_string()))?
            .map_err(|e| crate::GpuError::Readback(e.to_string()))?;
        let out = {
            let view = staging
                .get_mapped_range(..)
                .map_err(|e| crate::GpuError::Readback(e.to_string()))?;
            bytemuck::pod_collect_to_vec(&view[..])
        };
        staging.unmap();
        Ok(out)
    }

    /// Writes raw contents into the start of a buffer (tests feed stages random inputs this
    /// way); refuses more bytes than the buffer's used part.
    pub fn write_buffer<T: Pod>(&self, which: DemBuffer, data: &[T]) -> Result<(), DemError> {
        let (dst, offset, size) = self.buffer(which);
        let bytes: &[u8] = bytemuck::cast_slice(data);
        if bytes.len() as u64 > size || bytes.len() % 4 != 0 {
            return Err(DemError::Limit {
                what: format!("raw write into {which:?}"),
                limit: "the buffer's used size",
                requested: bytes.len() as u64,
                max: size,
            });
        }
        self.ctx.queue.write_buffer(dst, offset, bytes);
        Ok(())
    }

    /// The particle positions buffer, `vec4<f32>` per particle (xyz: sim units, w: body id),
    /// for drawing in place without a read-back (`render::ParticleSource::Gpu` with
    /// [`GpuDemSim::particles`] as the count).
    pub fn positions_buffer(&self) -> &wgpu::Buffer {
        &self.buf.positions
    }

    /// Particle positions (sim units), blocking.
    pub fn read_positions(&self, out: &mut Vec<[f32; 3]>) -> Result<(), DemError> {
        let p: Vec<[f32; 4]> = self.read_buffer(DemBuffer::Positions)?;
        out.clear();
        out.extend(p.iter().map(|v| [v[0], v[1], v[2]]));
        Ok(())
    }

    /// Body states (sim units), blocking.
    pub fn read_bodies(&self, out: &mut Vec<BodyState>) -> Result<(), DemError> {
        let d: Vec<BodyDyn> = self.read_buffer(DemBuffer::BodyDyn)?;
        out.clear();
        out.extend(d.iter().enumerate().map(|(k, b)| BodyState {
            kind: self.kinds[k],
            position: [b.pos[0], b.pos[1], b.pos[2]],
            orientation: b.q,
            velocity: [b.vel[0], b.vel[1], b.vel[2]],
            angular_velocity: [b.omega[0], b.omega[1], b.omega[2]],
            frozen: self.frozen[k],
        }));
        Ok(())
    }

    /// The configuration.
    pub fn config(&self) -> &SimConfig {
        &self.config
    }
    /// Grid geometry.
    pub fn grid(&self) -> &GridParams {
        &self.grid
    }
    /// Contact constants with the substep.
    pub fn contact_params(&self) -> &ContactParams {
        &self.contact
    }
    /// Gravity in sim units.
    pub fn gravity(&self) -> Vec3 {
        Vec3::from(self.params.gravity)
    }
    /// Substeps per 20 ms frame.
    pub fn substeps_per_frame(&self) -> u32 {
        self.substeps
    }
    /// Particles uploaded.
    pub fn particles(&self) -> usize {
        self.params.n_particles as usize
    }
    /// Bodies uploaded.
    pub fn bodies(&self) -> usize {
        self.params.n_bodies as usize
    }
    /// Particle capacity.
    pub fn particle_capacity(&self) -> usize {
        self.particle_capacity
    }
    /// Body capacity.
    pub fn body_capacity(&self) -> usize {
        self.body_capacity
    }
    /// Bedrock samples the bedrock buffer holds.
    pub fn bedrock_samples(&self) -> usize {
        self.bedrock_samples
    }
    /// Frames stepped.
    pub fn frame(&self) -> u64 {
        self.frame
    }
    /// The fault that stopped the sim, once its statistics arrived.
    pub fn fault(&self) -> Option<&GranularError> {
        self.fault.as_ref()
    }
    /// GPU bytes by part (all at capacity).
    pub fn gpu_bytes(&self) -> GpuBytes {
        self.bytes
    }
    /// GPU bytes per particle of capacity: per-particle state and grid scratch plus the cells,
    /// without the contact history (see [`GpuBytes`]).
    pub fn bytes_per_particle_state_grid(&self) -> f64 {
        let b = self.bytes;
        (b.particle_state + b.particle_grid + b.cells) as f64 / self.particle_capacity as f64
    }
    /// The device context.
    pub fn context(&self) -> &GpuContext {
        &self.ctx
    }
}
