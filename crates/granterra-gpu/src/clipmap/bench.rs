//! The clipmap benchmark behind `granterra bench clipmap`: the paper's Table 1 protocol.
//!
//! Ten seeded terrains (six 512 x 512, four 1024 x 1024) are each viewed from a corner so the
//! whole terrain is in view, rendered offscreen at 1920 x 1080 for `runs` runs of
//! `frames_per_run` frames, with and without shadows. Every frame is submitted; at most
//! [`FRAMES_IN_FLIGHT`] frames are in flight (like a swap chain) and each run ends by waiting
//! for the queue, so the time counts finished frames. Reported per terrain and shadow setting:
//! mean and standard deviation of frames per second over the runs, triangles per frame, host
//! memory (resident set) and the GPU bytes the renderer and target allocated.

use std::time::Instant;

use glam::Vec3;
use granterra_core::heightfield::{GeneratorKind, GeneratorSpec, Heightfield, generate};

use super::renderer::{ClipmapOptions, ClipmapRenderer};
use crate::camera::Camera;
use crate::offscreen::OffscreenTarget;
use crate::{GpuContext, GpuError};

/// Frames allowed in flight before the benchmark waits for the oldest one.
pub const FRAMES_IN_FLIGHT: usize = 2;

/// Which shadow settings to measure.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
pub enum ShadowSetting {
    /// Without shadows only.
    Off,
    /// With shadows only.
    On,
    /// Both, without first.
    Both,
}

impl ShadowSetting {
    fn settings(self) -> &'static [bool] {
        match self {
            ShadowSetting::Off => &[false],
            ShadowSetting::On => &[true],
            ShadowSetting::Both => &[false, true],
        }
    }
}

/// One benchmark terrain: a generator spec (its `size` and `seed` name it).
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct BenchTerrain {
    /// Short name, e.g. `"fbm-512-s1"`.
    pub name: String,
    /// The generator spec.
    #[serde(skip)]
    pub spec: GeneratorSpec,
}

/// The paper's ten terrains: six 512 x 512 and four 1024 x 1024, seeded, of mixed kinds
/// (fBm, dunes, ridges).
pub fn paper_terrains() -> Vec<BenchTerrain> {
    let kinds = [
        GeneratorKind::Fbm,
        GeneratorKind::Dunes,
        GeneratorKind::Ridges,
    ];
    let mut out = Vec::new();
    for i in 0..10u64 {
        let side = if i < 6 { 512 } else { 1024 };
        let kind = kinds[i as usize % 3];
        let spec = GeneratorSpec {
            kind,
            size: [side, side],
            seed: 1 + i,
            amplitude_m: if kind == GeneratorKind::Dunes {
                10.0
            } else {
                side as f32 / 10.0
            },
            wavelength_m: if kind == GeneratorKind::Dunes {
                60.0
            } else {
                side as f32 / 3.0
            },
            ..GeneratorSpec::default()
        };
        let kind_name = match kind {
            GeneratorKind::Fbm => "fbm",
            GeneratorKind::Dunes => "dunes",
            GeneratorKind::Ridges => "ridges",
            GeneratorKind::Slope => "slope",
            GeneratorKind::Flat => "flat",
        };
        out.push(BenchTerrain {
            name: format!("{kind_name}-{side}-s{}", 1 + i),
            spec,
        });
    }
    out
}

/// Options of [`run`].
#[derive(Debug, Clone)]
pub struct ClipmapBenchOptions {
    /// Target width, pixels (default: 1920).
    pub width: u32,
    /// Target height, pixels (default: 1080).
    pub height: u32,
    /// Runs per terrain and shadow setting (default: 5).
    pub runs: u32,
    /// Frames per run (default: 200; a few suffice on a software rasteriser).
    pub frames_per_run: u32,
    /// Frames rendered before the first run, not timed (default: 5).
    pub warmup_frames: u32,
    /// Shadow settings measured (default: both).
    pub shadows: ShadowSetting,
    /// Terrains (default: [`paper_terrains`]).
    pub terrains: Vec<BenchTerrain>,
    /// Renderer options; `shadows` is overridden per setting (default: `ClipmapOptions` defaults).
    pub clipmap: ClipmapOptions,
}

impl Default for ClipmapBenchOptions {
    fn default() -> Self {
        Self {
            width: 1920,
            height: 1080,
            runs: 5,
            frames_per_run: 200,
            warmup_frames: 5,
            shadows: ShadowSetting::Both,
            terrains: paper_terrains(),
            clipmap: ClipmapOptions::default(),
        }
    }
}

/// The measurements of one terrain at one shadow setting.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct ClipmapBenchResult {
    /// Terrain name.
    pub terrain: String,
    /// Samples along x and z.
    pub size: [usize; 2],
    /// Whether shadows were on.
    pub shadows: bool,
    /// Frames per second of each run.
    pub fps_runs: Vec<f64>,
    /// Mean of `fps_runs`.
    pub fps_mean: f64,
    /// Sample standard deviation of `fps_runs` (0 for one run).
    pub fps_std: f64,
    /// Triangles per terrain pass.
    pub triangles_per_frame: u64,
    /// Levels of the clipmap.
    pub levels: u32,
    /// Finest level drawn from the benchmark camera.
    pub finest_drawn_level: u32,
    /// Resident set size of the process after the runs, bytes (0 where unknown).
    pub host_rss_bytes: u64,
    /// GPU bytes of the renderer's buffers and textures plus the target.
    pub gpu_bytes: u64,
}

/// The whole benchmark report.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct ClipmapBenchReport {
    /// Adapter name.
    pub adapter: String,
    /// Adapter backend (e.g. "Vulkan").
    pub backend: String,
    /// Target width, pixels.
    pub width: u32,
    /// Target height, pixels.
    pub height: u32,
    /// Runs per setting.
    pub runs: u32,
    /// Frames per run.
    pub frames_per_run: u32,
    /// Vertices per level side.
    pub n: u32,
    /// One entry per terrain and shadow setting.
    pub results: Vec<ClipmapBenchResult>,
}

/// Resident set size of this process, bytes (Linux `/proc/self/statm`; 0 elsewhere).
pub fn host_rss_bytes() -> u64 {
    std::fs::read_to_string("/proc/self/statm")
        .ok()
        .and_then(|s| s.split_whitespace().nth(1)?.parse::<u64>().ok())
        .map_or(0, |pages| pages * 4096)
}

/// The benchmark camera: above a corner of the terrain, looking at its centre, so the whole
/// terrain is in view.
pub fn corner_camera(hf: &Heightfield) -> Camera {
    let [ex, ez] = hf.extent();
    let o = hf.origin();
    let (lo, hi) = hf
        .data()
        .iter()
        .fold((f32::INFINITY, f32::NEG_INFINITY), |(a, b), &h| {
            (a.min(h), b.max(h))
        });
    let side = ex.max(ez);
    let centre = Vec3::new(o[0] + ex * 0.5, (lo + hi) * 0.5, o[1] + ez * 0.5);
    let eye = Vec3::new(o[0] - 0.05 * ex, hi + 0.45 * side, o[1] - 0.05 * ez);
    Camera {
        eye,
        target: centre,
        fov_y_deg: 60.0,
        near: 1.0,
        far: 8.0 * side,
        ..Camera::default()
    }
}

fn mean_std(v: &[f64]) -> (f64, f64) {
    if v.is_empty() {
        return (0.0, 0.0);
    }
    let mean = v.iter().sum::<f64>() / v.len() as f64;
    if v.len() < 2 {
        return (mean, 0.0);
    }
    let var = v.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / (v.len() - 1) as f64;
    (mean, var.sqrt())
}

/// Renders `frames` frames, keeping at most [`FRAMES_IN_FLIGHT`] in flight, and waits for the
/// last one.
fn render_frames(
    ctx: &GpuContext,
    renderer: &ClipmapRenderer,
    target: &OffscreenTarget,
    frames: u32,
) -> Result<(), GpuError> {
    let mut in_flight = std::collections::VecDeque::new();
    for _ in 0..frames {
        let mut encoder = ctx
            .device
            .create_command_encoder(&wgpu::CommandEncoderDescriptor {
                label: Some("clipmap bench frame"),
            });
        renderer.render(&mut encoder, &target.color_view, &target.depth_view);
        in_flight.push_back(ctx.queue.submit([encoder.finish()]));
        if in_flight.len() > FRAMES_IN_FLIGHT
            && let Some(oldest) = in_flight.pop_front()
        {
            ctx.device.poll(wgpu::PollType::Wait {
                submission_index: Some(oldest),
                timeout: None,
            })?;
        }
    }
    ctx.wait_idle()
}

/// Runs the benchmark. `progress` is called with a line per finished setting.
pub fn run(
    ctx: &GpuContext,
    options: &ClipmapBenchOptions,
    mut progress: impl FnMut(&ClipmapBenchResult),
) -> Result<ClipmapBenchReport, GpuError> {
    if options.runs == 0 || options.frames_per_run == 0 {
        return Err(GpuError::InvalidOption {
            field: "ClipmapBenchOptions::runs/frames_per_run",
            value: format!("{}/{}", options.runs, options.frames_per_run),
            reason: "must both be at least 1",
        });
    }
    let target = OffscreenTarget::new(ctx, options.width, options.height)?;
    let mut results = Vec::new();
    for terrain in &options.terrains {
        let mut hf = generate(&terrain.spec).map_err(|e| GpuError::Terrain {
            name: terrain.name.clone(),
            reason: e.to_string(),
        })?;
        let camera = corner_camera(&hf);
        for &shadows in options.shadows.settings() {
            let clip = ClipmapOptions {
                shadows,
                color_format: OffscreenTarget::COLOR_FORMAT,
                depth_format: OffscreenTarget::DEPTH_FORMAT,
                ..options.clipmap.clone()
            };
            let mut renderer = ClipmapRenderer::new(ctx, &hf, &clip)?;
            renderer.update(ctx, &mut hf, &camera, target.aspect());
            render_frames(ctx, &renderer, &target, options.warmup_frames.max(1))?;
            let mut fps_runs = Vec::new();
            for _ in 0..options.runs {
                let start = Instant::now();
                render_frames(ctx, &renderer, &target, options.frames_per_run)?;
                let secs = start.elapsed().as_secs_f64().max(1e-9);
                fps_runs.push(options.frames_per_run as f64 / secs);
            }
            let (fps_mean, fps_std) = mean_std(&fps_runs);
            let stats = renderer.stats();
            let result = ClipmapBenchResult {
                terrain: terrain.name.clone(),
                size: terrain.spec.size,
                shadows,
                fps_runs,
                fps_mean,
                fps_std,
                triangles_per_frame: stats.triangles_per_frame,
                levels: stats.levels,
                finest_drawn_level: stats.finest_drawn_level,
                host_rss_bytes: host_rss_bytes(),
                gpu_bytes: stats.gpu_bytes + target.gpu_bytes(),
            };
            progress(&result);
            results.push(result);
        }
    }
    Ok(ClipmapBenchReport {
        adapter: ctx.adapter_info.name.clone(),
        backend: format!("{:?}", ctx.adapter_info.backend),
        width: options.width,
        height: options.height,
        runs: options.runs,
        frames_per_run: options.frames_per_run,
        n: options.clipmap.n,
        results,
    })
}
