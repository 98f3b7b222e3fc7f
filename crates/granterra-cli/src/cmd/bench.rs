//! `granterra bench clipmap` (the paper's Table 1 protocol), `granterra bench dem` (the CPU
//! stepper on a settled bed) and `granterra bench convert` (the three conversions): a readable
//! table, or JSON with `--json`.

use anyhow::{Result, bail};
use granterra_core::convert::bench::{ConvertBenchReport, Timing};
use granterra_core::granular::GranularModel;
use granterra_core::granular::bench::{DemBenchOptions, DemBenchReport, dem_bench};
use granterra_core::mesh::TriMesh;
use granterra_gpu::clipmap::bench::{ClipmapBenchOptions, ClipmapBenchReport, ShadowSetting};
use granterra_gpu::{ContextOptions, GpuContext};

use super::scenario::Backend;

/// `granterra bench <what>`.
#[derive(Debug, clap::Args)]
pub struct BenchArgs {
    #[command(subcommand)]
    pub what: BenchWhat,
}

/// The benchmarks.
#[derive(Debug, clap::Subcommand)]
pub enum BenchWhat {
    /// Clipmap terrain rendering: ten seeded terrains from a corner at 1920 x 1080, frames per
    /// second with and without shadows, triangles per frame, host and GPU memory.
    Clipmap(ClipmapArgs),
    /// The DEM stepper on a settled bed of granules: particle-steps per second, substeps per
    /// frame, real-time factor, memory per particle.
    Dem(DemArgs),
    /// The conversions: heightfield -> granules (100k granules), granules -> heightfield at
    /// 1024 x 1024 (CPU and GPU), mesh -> particle shell for the bunny at the paper's Figure 1
    /// densities 0.25 and 0.5. Medians of --runs runs.
    Convert(ConvertArgs),
}

/// `granterra bench convert`.
#[derive(Debug, clap::Args)]
pub struct ConvertArgs {
    /// Timed runs per measurement (after one untimed warm-up).
    #[arg(long, default_value_t = 5, value_name = "N")]
    pub runs: usize,
    /// Side of the depth image, pixels.
    #[arg(long, default_value_t = 1024, value_name = "PX")]
    pub resolution: u32,
    /// The mesh converted to shells (.obj/.gltf/.glb).
    #[arg(long, default_value = "assets/models/bunny.obj", value_name = "FILE")]
    pub mesh: std::path::PathBuf,
    /// Skip the GPU part.
    #[arg(long)]
    pub no_gpu: bool,
    /// Print the report as JSON.
    #[arg(long)]
    pub json: bool,
}

/// Shadow settings of the clipmap benchmark.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum Shadows {
    /// Without shadows.
    Off,
    /// With shadows.
    On,
    /// Both.
    Both,
}

/// `granterra bench clipmap`.
#[derive(Debug, clap::Args)]
pub struct ClipmapArgs {
    /// Print the report as JSON.
    #[arg(long)]
    pub json: bool,
    /// Runs per terrain and shadow setting.
    #[arg(long, default_value_t = 5, value_name = "N")]
    pub runs: u32,
    /// Frames per run.
    #[arg(long, default_value_t = 200, value_name = "N")]
    pub frames: u32,
    /// Target width in pixels.
    #[arg(long, default_value_t = 1920, value_name = "W")]
    pub width: u32,
    /// Target height in pixels.
    #[arg(long, default_value_t = 1080, value_name = "H")]
    pub height: u32,
    /// Shadow settings measured.
    #[arg(long, value_enum, default_value_t = Shadows::Both)]
    pub shadows: Shadows,
    /// Measure only the first N of the ten terrains.
    #[arg(long, value_name = "N")]
    pub terrains: Option<usize>,
}

/// `granterra bench dem`.
#[derive(Debug, clap::Args)]
pub struct DemArgs {
    /// Backend that steps the bed.
    #[arg(long, value_enum, default_value_t = Backend::Cpu)]
    pub backend: Backend,
    /// Granules in the bed (about; the lattice fill rounds).
    #[arg(long, default_value_t = 5_832, value_name = "N")]
    pub granules: usize,
    /// Substeps timed (settling is not timed).
    #[arg(long, default_value_t = 2_000, value_name = "K")]
    pub steps: usize,
    /// Worker threads (default: one per core).
    #[arg(long, value_name = "T")]
    pub threads: Option<usize>,
    /// The model that steps the bed: `dem`, `pbd` (position-based), or `both` one after the
    /// other in the same run (CPU only; JSON: an array of the two reports).
    #[arg(long, value_enum, default_value_t = ModelChoice::Dem)]
    pub model: ModelChoice,
    /// Print the report as JSON.
    #[arg(long)]
    pub json: bool,
}

/// The models `bench dem` can time.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum ModelChoice {
    /// The discrete element method.
    Dem,
    /// The position-based model.
    Pbd,
    /// Both, the DEM first.
    Both,
}

/// Entry point of `granterra bench`.
pub fn main(args: BenchArgs) -> Result<()> {
    match args.what {
        BenchWhat::Clipmap(a) => clipmap(a),
        BenchWhat::Dem(a) => dem(a),
        BenchWhat::Convert(a) => convert(a),
    }
}

fn clipmap(a: ClipmapArgs) -> Result<()> {
    if a.runs == 0 {
        bail!("--runs: must be at least 1");
    }
    if a.frames == 0 {
        bail!("--frames: must be at least 1");
    }
    let mut options = ClipmapBenchOptions {
        width: a.width,
        height: a.height,
        runs: a.runs,
        frames_per_run: a.frames,
        shadows: match a.shadows {
            Shadows::Off => ShadowSetting::Off,
            Shadows::On => ShadowSetting::On,
            Shadows::Both => ShadowSetting::Both,
        },
        ..Default::default()
    };
    if let Some(n) = a.terrains {
        if n == 0 || n > options.terrains.len() {
            bail!(
                "--terrains: {n} is not between 1 and {}",
                options.terrains.len()
            );
        }
        options.terrains.truncate(n);
    }
    let ctx = GpuContext::new(&ContextOptions::default())?;
    eprintln!(
        "bench clipmap on {} ({:?}): {} x {}, {} runs of {} frames",
        ctx.adapter_name(),
        ctx.adapter_info.backend,
        a.width,
        a.height,
        a.runs,
        a.frames
    );
    let report = granterra_gpu::clipmap::bench::run(&ctx, &options, |r| {
        eprintln!(
            "  {:<14} shadows {:<3} {:>9.1} +- {:>6.1} fps",
            r.terrain,
            if r.shadows { "on" } else { "off" },
            r.fps_mean,
            r.fps_std
        );
    })?;
    if a.json {
        println!("{}", serde_json::to_string_pretty(&report)?);
    } else {
        print!("{}", clipmap_table(&report));
    }
    Ok(())
}

/// The clipmap report as a text table.
pub fn clipmap_table(r: &ClipmapBenchReport) -> String {
    let mut s = format!(
        "clipmap benchmark: {} ({}), {} x {}, n = {}, {} runs of {} frames\n",
        r.adapter, r.backend, r.width, r.height, r.n, r.runs, r.frames_per_run
    );
    s += &format!(
        "{:<16} {:>11} {:>7} {:>10} {:>8} {:>12} {:>7} {:>10} {:>10}\n",
        "terrain",
        "size",
        "shadows",
        "fps mean",
        "fps std",
        "triangles",
        "levels",
        "host MiB",
        "GPU MiB"
    );
    let mib = |b: u64| b as f64 / (1024.0 * 1024.0);
    for x in &r.results {
        s += &format!(
            "{:<16} {:>11} {:>7} {:>10.1} {:>8.1} {:>12} {:>7} {:>10.1} {:>10.1}\n",
            x.terrain,
            format!("{}x{}", x.size[0], x.size[1]),
            if x.shadows { "on" } else { "off" },
            x.fps_mean,
            x.fps_std,
            x.triangles_per_frame,
            x.levels,
            mib(x.host_rss_bytes),
            mib(x.gpu_bytes)
        );
    }
    for shadows in [false, true] {
        let v: Vec<f64> = r
            .results
            .iter()
            .filter(|x| x.shadows == shadows)
            .map(|x| x.fps_mean)
            .collect();
        if !v.is_empty() {
            s += &format!(
                "mean over terrains, shadows {}: {:.1} fps (the paper: {} fps)\n",
                if shadows { "on" } else { "off" },
                v.iter().sum::<f64>() / v.len() as f64,
                if shadows { 776 } else { 949 }
            );
        }
    }
    s
}

fn dem(a: DemArgs) -> Result<()> {
    if a.granules == 0 {
        bail!("--granules: must be at least 1");
    }
    if a.steps == 0 {
        bail!("--steps: must be at least 1");
    }
    if a.threads == Some(0) {
        bail!("--threads: must be at least 1");
    }
    let opts = DemBenchOptions {
        granules: a.granules,
        steps: a.steps,
        threads: a.threads.unwrap_or(0),
        model: GranularModel::Dem,
    };
    let models: &[GranularModel] = match a.model {
        ModelChoice::Dem => &[GranularModel::Dem],
        ModelChoice::Pbd => &[GranularModel::Pbd],
        ModelChoice::Both => &[GranularModel::Dem, GranularModel::Pbd],
    };
    if a.backend == Backend::Gpu {
        if a.model != ModelChoice::Dem {
            bail!("--model: the GPU backend steps the DEM only");
        }
        let ctx = GpuContext::new(&ContextOptions::default())?;
        let report = granterra_gpu::dem::bench::run(&ctx, &opts)?;
        if a.json {
            println!("{}", serde_json::to_string_pretty(&report)?);
        } else {
            print!(
                "{}",
                dem_table(&report.report, &format!("gpu ({})", report.adapter))
            );
            println!("settle on the GPU (not timed): {:.2} s", report.settle_s);
        }
        return Ok(());
    }
    let mut reports = Vec::new();
    for &model in models {
        let report = dem_bench(&DemBenchOptions { model, ..opts })?;
        if !a.json {
            if !reports.is_empty() {
                println!();
            }
            print!("{}", dem_table(&report, "cpu"));
        }
        reports.push(report);
    }
    if a.json {
        let text = if reports.len() == 1 {
            serde_json::to_string_pretty(&reports[0])?
        } else {
            serde_json::to_string_pretty(&reports)?
        };
        println!("{text}");
    }
    Ok(())
}

/// The DEM report as a text table.
pub fn dem_table(r: &DemBenchReport, backend: &str) -> String {
    let mut rows: Vec<(&str, String)> = vec![
        ("backend", backend.to_owned()),
        (
            "model",
            match r.model {
                GranularModel::Dem => "dem",
                GranularModel::Pbd => "pbd (position-based)",
            }
            .to_owned(),
        ),
        ("granules", r.granules.to_string()),
        ("particles", r.particles.to_string()),
        ("threads", r.threads.to_string()),
        ("settle frames (not timed)", r.settle_frames.to_string()),
        ("substeps timed", r.steps.to_string()),
        ("wall time", format!("{:.3} s", r.wall_s)),
        (
            "particle-steps per second",
            format!("{:.3e}", r.particle_steps_per_s),
        ),
        ("substeps per 20 ms frame", r.substeps_per_frame.to_string()),
        ("contact passes per frame", r.passes_per_frame.to_string()),
        ("real-time factor", format!("{:.3}", r.real_time_factor)),
        ("contacts (last substep)", r.contacts.to_string()),
        (
            "buffer bytes per particle",
            format!("{:.1} B", r.bytes_per_particle),
        ),
    ];
    if let Some(p) = r.peak_rss_bytes {
        rows.push((
            "peak resident memory",
            format!("{:.1} MiB", p as f64 / (1024.0 * 1024.0)),
        ));
    }
    let w = rows.iter().map(|(k, _)| k.len()).max().unwrap_or(0);
    rows.iter()
        .map(|(k, v)| format!("{k:<w$}  {v}\n"))
        .collect()
}

/// The GPU part of `bench convert`: the depth pass at the same resolution on the same
/// particles, then the CPU splice.
#[derive(Debug, serde::Serialize)]
pub struct GpuConvertBench {
    /// Adapter name.
    pub adapter: String,
    /// Graphics API backend.
    pub backend: String,
    /// Depth image side, pixels.
    pub resolution: u32,
    /// Particles rendered.
    pub particles: usize,
    /// Upload, draw and read-back of the depth image (waited for).
    pub render: Timing,
    /// Render, read-back and the CPU splice.
    pub total: Timing,
    /// RMS difference of the spliced heights from the CPU path's, particle diameters.
    pub rms_vs_cpu_d: f64,
}

/// `bench convert`'s whole report.
#[derive(Debug, serde::Serialize)]
pub struct ConvertReport {
    /// The CPU measurements.
    #[serde(flatten)]
    pub cpu: ConvertBenchReport,
    /// The GPU depth pass; `null` when skipped.
    pub to_heightfield_gpu: Option<GpuConvertBench>,
    /// Why the GPU part was skipped, if it was.
    pub gpu_note: Option<String>,
}

fn convert(a: ConvertArgs) -> Result<()> {
    if a.runs == 0 {
        bail!("--runs: must be at least 1");
    }
    if a.resolution == 0 || a.resolution > 16_384 {
        bail!("--resolution: {} is not between 1 and 16384", a.resolution);
    }
    let mesh = TriMesh::load(&a.mesh)?;
    let name = a.mesh.display().to_string();
    eprintln!(
        "bench convert: {} runs each, {}^2 depth image, shells of {name}",
        a.runs, a.resolution
    );
    let cpu =
        granterra_core::convert::bench::run_cpu(a.runs, a.resolution, &mesh, &name, &[0.25, 0.5])?;
    let (gpu, gpu_note) = if a.no_gpu {
        (None, Some("skipped (--no-gpu)".to_owned()))
    } else {
        match GpuContext::new(&ContextOptions::default()) {
            Ok(ctx) => (Some(convert_gpu(&ctx, a.runs, a.resolution)?), None),
            Err(e) => (None, Some(format!("skipped: {e}"))),
        }
    };
    let report = ConvertReport {
        cpu,
        to_heightfield_gpu: gpu,
        gpu_note,
    };
    if a.json {
        println!("{}", serde_json::to_string_pretty(&report)?);
    } else {
        print!("{}", convert_table(&report));
    }
    Ok(())
}

fn convert_gpu(ctx: &GpuContext, runs: usize, resolution: u32) -> Result<GpuConvertBench> {
    use granterra_core::convert::bench::{bench_terrain, placed_positions, time_runs};
    use granterra_core::convert::{
        ToGranulesOptions, ToHeightfieldOptions, camera_for_patch, depth_render, splice_depth,
        to_granules,
    };
    let (hf, spec) = bench_terrain();
    let patch = to_granules(&hf, &spec, &ToGranulesOptions::default())?;
    let positions = placed_positions(&patch);
    let r = 0.5 * spec.particle_scale_m;
    let cam = camera_for_patch(&hf, &spec, &positions, r)?;
    let renderer = granterra_gpu::depth::GpuDepthRenderer::new(ctx);
    let opts = ToHeightfieldOptions {
        resolution: [resolution, resolution],
        ..Default::default()
    };
    let (render, _) = time_runs(runs, || {
        renderer
            .render(ctx, &positions, r, &cam, resolution, resolution)?
            .wait(ctx)
    })?;
    let (total, gpu_hf) = time_runs(runs, || -> Result<_> {
        let img = renderer
            .render(ctx, &positions, r, &cam, resolution, resolution)?
            .wait(ctx)?;
        let mut h = hf.clone();
        splice_depth(&mut h, &spec, &img, &opts)?;
        Ok(h)
    })?;
    let mut cpu_hf = hf.clone();
    let img = depth_render(&positions, r, &cam, resolution, resolution)?;
    let rep = splice_depth(&mut cpu_hf, &spec, &img, &opts)?;
    let (mut s2, mut n) = (0.0f64, 0usize);
    for z in rep.blended.z0..rep.blended.z1() {
        for x in rep.blended.x0..rep.blended.x1() {
            let d = f64::from(gpu_hf.get(x, z) - cpu_hf.get(x, z));
            s2 += d * d;
            n += 1;
        }
    }
    Ok(GpuConvertBench {
        adapter: ctx.adapter_name().to_owned(),
        backend: format!("{:?}", ctx.adapter_info.backend),
        resolution,
        particles: positions.len(),
        render,
        total,
        rms_vs_cpu_d: (s2 / n.max(1) as f64).sqrt() / f64::from(spec.particle_scale_m),
    })
}

/// The convert report as a text table.
pub fn convert_table(r: &ConvertReport) -> String {
    let ms = |t: &Timing| format!("{:>10.2} ms", 1e3 * t.median_s);
    let c = &r.cpu;
    let mut s = format!(
        "convert benchmark: medians of {} runs, {} threads\n",
        c.runs, c.threads
    );
    let g = &c.to_granules;
    s += &format!(
        "heightfield -> granules          {}  {} granules ({} live), {} particles, {} chunks\n",
        ms(&g.timing),
        g.granules,
        g.live,
        g.particles,
        g.chunks
    );
    let h = &c.to_heightfield_cpu;
    s += &format!(
        "granules -> heightfield, CPU     {}  {}^2, {} particles (render {:.2} ms, splice {:.2} ms)\n",
        ms(&h.total),
        h.resolution,
        h.particles,
        1e3 * h.render.median_s,
        1e3 * h.splice.median_s
    );
    match (&r.to_heightfield_gpu, &r.gpu_note) {
        (Some(gp), _) => {
            s += &format!(
                "granules -> heightfield, GPU     {}  {}^2 on {} ({}), render + read-back {:.2} ms, \
                 {:.4} d RMS from the CPU\n",
                ms(&gp.total),
                gp.resolution,
                gp.adapter,
                gp.backend,
                1e3 * gp.render.median_s,
                gp.rms_vs_cpu_d
            );
        }
        (None, Some(note)) => s += &format!("granules -> heightfield, GPU     {note}\n"),
        (None, None) => {}
    }
    for sh in &c.shells {
        s += &format!(
            "mesh -> shell, density {:<5}    {}  {} particles ({} by the paper's rule) at {:.4} m, {}\n",
            sh.density,
            ms(&sh.timing),
            sh.particles,
            sh.boundary_particles,
            sh.particle_scale_m,
            c.mesh
        );
    }
    s
}
