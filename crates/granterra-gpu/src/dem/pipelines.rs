//! The compiled DEM stages: one WGSL file per stage, each prefixed with
//! `shaders/shared/common.wgsl`, compiled once and shared by every simulation of a pool.

use crate::{GpuContext, GpuError};

/// The shared structs and helpers prepended to every stage.
pub const COMMON_WGSL: &str = include_str!("shaders/shared/common.wgsl");

/// The stage files, by name.
pub const STAGE_SOURCES: [(&str, &str); 10] = [
    ("grid_clear", include_str!("shaders/grid_clear.wgsl")),
    ("grid_count", include_str!("shaders/grid_count.wgsl")),
    ("prefix_scan", include_str!("shaders/prefix_scan.wgsl")),
    ("grid_scatter", include_str!("shaders/grid_scatter.wgsl")),
    ("grid_reorder", include_str!("shaders/grid_reorder.wgsl")),
    (
        "contact_forces",
        include_str!("shaders/contact_forces.wgsl"),
    ),
    ("body_reduce", include_str!("shaders/body_reduce.wgsl")),
    ("integrate", include_str!("shaders/integrate.wgsl")),
    (
        "particle_update",
        include_str!("shaders/particle_update.wgsl"),
    ),
    ("rest_detect", include_str!("shaders/rest_detect.wgsl")),
];

/// One compute pipeline per entry point (default layouts derived from the shaders).
#[derive(Debug)]
pub struct DemPipelines {
    /// `grid_clear.wgsl`.
    pub grid_clear: wgpu::ComputePipeline,
    /// `grid_count.wgsl`.
    pub grid_count: wgpu::ComputePipeline,
    /// `prefix_scan.wgsl`, per-block scan.
    pub scan_blocks: wgpu::ComputePipeline,
    /// `prefix_scan.wgsl`, add of the scanned block sums.
    pub scan_add: wgpu::ComputePipeline,
    /// `grid_scatter.wgsl`, scatter by rank.
    pub grid_scatter: wgpu::ComputePipeline,
    /// `grid_scatter.wgsl`, per-cell ordering by particle index.
    pub grid_cell_sort: wgpu::ComputePipeline,
    /// `grid_reorder.wgsl`.
    pub grid_reorder: wgpu::ComputePipeline,
    /// `contact_forces.wgsl`.
    pub contact_forces: wgpu::ComputePipeline,
    /// `body_reduce.wgsl`, one invocation per small body.
    pub body_reduce: wgpu::ComputePipeline,
    /// `body_reduce.wgsl`, one workgroup per object.
    pub body_reduce_object: wgpu::ComputePipeline,
    /// `integrate.wgsl`.
    pub integrate: wgpu::ComputePipeline,
    /// `particle_update.wgsl`.
    pub particle_update: wgpu::ComputePipeline,
    /// `rest_detect.wgsl`, per-body timers and partial sums.
    pub rest_detect: wgpu::ComputePipeline,
    /// `rest_detect.wgsl`, final sums, state and dispatch arguments.
    pub rest_finish: wgpu::ComputePipeline,
}

impl DemPipelines {
    /// Compiles every stage; a shader or pipeline error is returned as [`GpuError::Wgpu`].
    pub fn new(ctx: &GpuContext) -> Result<Self, GpuError> {
        ctx.check()?;
        let device = &ctx.device;
        let modules: Vec<wgpu::ShaderModule> = STAGE_SOURCES
            .iter()
            .map(|(name, src)| {
                device.create_shader_module(wgpu::ShaderModuleDescriptor {
                    label: Some(name),
                    source: wgpu::ShaderSource::Wgsl(format!("{COMMON_WGSL}\n{src}").into()),
                })
            })
            .collect();
        let module = |name: &str| {
            let k = STAGE_SOURCES
                .iter()
                .position(|(n, _)| *n == name)
                .expect("stage file listed in STAGE_SOURCES");
            &modules[k]
        };
        let pipe = |file: &str, entry: &str| {
            device.create_compute_pipeline(&wgpu::ComputePipelineDescriptor {
                label: Some(entry),
                layout: None,
                module: module(file),
                entry_point: Some(entry),
                compilation_options: Default::default(),
                cache: None,
            })
        };
        let p = Self {
            grid_clear: pipe("grid_clear", "grid_clear"),
            grid_count: pipe("grid_count", "grid_count"),
            scan_blocks: pipe("prefix_scan", "scan_blocks"),
            scan_add: pipe("prefix_scan", "scan_add"),
            grid_scatter: pipe("grid_scatter", "grid_scatter"),
            grid_cell_sort: pipe("grid_scatter", "grid_cell_sort"),
            grid_reorder: pipe("grid_reorder", "grid_reorder"),
            contact_forces: pipe("contact_forces", "contact_forces"),
            body_reduce: pipe("body_reduce", "body_reduce"),
            body_reduce_object: pipe("body_reduce", "body_reduce_object"),
            integrate: pipe("integrate", "integrate"),
            particle_update: pipe("particle_update", "particle_update"),
            rest_detect: pipe("rest_detect", "rest_detect"),
            rest_finish: pipe("rest_detect", "rest_finish"),
        };
        ctx.wait_idle()?;
        Ok(p)
    }
}
