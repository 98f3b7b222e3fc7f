//! `granterra run SCENE`: a headless run (offscreen frames with the clipmap renderer) or, with
//! `--no-render`, the simulation alone; writes metrics, events, a summary, the heightfield,
//! particle files and plots into the output folder.

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{Context, Result, bail};
use granterra_core::metrics::{Event, EventLog, FrameRow, MetricsCsv, heap_bytes, rss_bytes};
use granterra_core::scene::{AnimationSpec, MAX_IMAGE_SIDE, Scene};
use granterra_gpu::clipmap::{ClipmapOptions, ClipmapRenderer};
use granterra_gpu::render::Compositing;
use granterra_gpu::{ContextOptions, GpuContext, OffscreenTarget};

use super::scenario::{Backend, FRAME_S, Scenario};
use crate::output::{OutputDir, RUN_FILES, finish_outputs, write_heightfield};
use crate::progress;

/// The flags `run` and `demo` share.
#[derive(Debug, Clone, Default, clap::Args)]
pub struct RunFlags {
    /// Backend of the granular simulation.
    #[arg(long, value_enum, default_value_t = Backend::Auto)]
    pub backend: Backend,
    /// Render offscreen, without a window (what `run` always does; `demo` and `view` fall back
    /// to it where there is no display).
    #[arg(long)]
    pub headless: bool,
    /// Simulate without drawing anything (no GPU adapter needed with `--backend cpu`).
    #[arg(long)]
    pub no_render: bool,
    /// Pace a world run's frames to 20 ms of wall time, as an interactive frame loop does: a
    /// frame that finishes early sleeps the rest (metrics.csv times the work, not the sleep).
    /// Work that runs on wall time (the to-granules worker thread, `conversion_budget_ms`)
    /// then spans as many frames as in a window; unpaced, a headless run steps as fast as it
    /// can and that work falls behind in simulated time. A scene's settle threads
    /// (`settle_thread`) run free on wall time when paced, and keep step with the simulated
    /// frames otherwise.
    #[arg(long)]
    pub realtime: bool,
    /// Simulated seconds, 50 frames of 20 ms each (default: the scene's `run.seconds`).
    #[arg(long, value_name = "S")]
    pub seconds: Option<f64>,
    /// Output folder (default: out/<scene name>).
    #[arg(long, value_name = "DIR")]
    pub out: Option<PathBuf>,
    /// Write a PNG frame every K frames, 0 for none (default: the scene's `run.frames_every`).
    #[arg(long, value_name = "K")]
    pub frames_every: Option<u32>,
    /// Image width in pixels (default: the scene's `run.width`).
    #[arg(long, value_name = "W", requires = "height")]
    pub width: Option<u32>,
    /// Image height in pixels (default: the scene's `run.height`).
    #[arg(long, value_name = "H", requires = "width")]
    pub height: Option<u32>,
    /// Render with shadow mapping.
    #[arg(long)]
    pub shadows: bool,
    /// Run the scene's patches at about this fraction of their particles, 0 < F <= 1 (every
    /// particle scale grows by F^(-1/3)); e.g. 0.01 runs the paper's scenes on the CPU.
    #[arg(long, value_name = "F")]
    pub shrink: Option<f32>,
    /// How terrain and particles are composited: `paper` (terrain, clear depth, particles,
    /// terrain again, with the fade-in) or `masked` (terrain cut away under live patches).
    #[arg(long, value_name = "MODE", value_parser = parse_compositing, default_value = "masked")]
    pub compositing: Compositing,
    /// With a window (`view`, `demo`): save the last frame drawn (terrain, particles, objects
    /// and overlay) to this PNG when the window closes (an existing file needs `--force`).
    #[arg(long, value_name = "PNG")]
    pub screenshot: Option<PathBuf>,
    /// Overwrite an existing `--screenshot` file.
    #[arg(long)]
    pub force: bool,
}

fn parse_compositing(s: &str) -> Result<Compositing, String> {
    s.parse::<Compositing>()
        .map_err(|_| format!("`{s}` is not a compositing; use `paper` or `masked`"))
}

/// `granterra run SCENE [flags]`.
#[derive(Debug, clap::Args)]
pub struct RunArgs {
    /// The scene TOML file.
    pub scene: PathBuf,
    #[command(flatten)]
    pub flags: RunFlags,
}

/// The settings of one run: the scene's `[run]` table overridden by the command line.
#[derive(Debug, Clone)]
pub struct Settings {
    /// Simulated seconds.
    pub seconds: f64,
    /// PNG every this many frames (0: none).
    pub frames_every: u32,
    /// Image width.
    pub width: u32,
    /// Image height.
    pub height: u32,
    /// Output folder.
    pub out: PathBuf,
    /// Simulation backend.
    pub backend: Backend,
    /// Whether frames are rendered.
    pub render: bool,
    /// Frames paced to 20 ms of wall time (`--realtime`).
    pub realtime: bool,
    /// Shadow mapping.
    pub shadows: bool,
    /// Fraction of the particles of every patch (`--shrink`, 1 = full size).
    pub shrink: f32,
    /// Compositing of terrain and particles.
    pub compositing: Compositing,
    /// The scene's `[run.animation]` (world scenes with rendering write `animation.gif`).
    pub animation: Option<AnimationSpec>,
}

impl Settings {
    /// Resolves the flags against the scene; `default_out` is used without `--out`.
    pub fn resolve(scene: &Scene, flags: &RunFlags, default_out: PathBuf) -> Result<Self> {
        let seconds = flags.seconds.unwrap_or(scene.run.seconds);
        if !(seconds.is_finite() && seconds > 0.0 && seconds <= 1.0e6) {
            bail!("--seconds: {seconds} is not a positive number of seconds (at most 1e6)");
        }
        let (width, height) = match (flags.width, flags.height) {
            (Some(w), Some(h)) => (w, h),
            _ => (scene.run.width, scene.run.height),
        };
        for (name, v) in [("--width", width), ("--height", height)] {
            if v == 0 || v > MAX_IMAGE_SIDE {
                bail!("{name}: {v} is not between 1 and {MAX_IMAGE_SIDE} pixels");
            }
        }
        let shrink = flags.shrink.unwrap_or(1.0);
        if !(shrink.is_finite() && shrink > 0.0 && shrink <= 1.0) {
            bail!("--shrink: {shrink} is not a fraction in (0, 1]");
        }
        Ok(Self {
            shrink,
            compositing: flags.compositing,
            seconds,
            frames_every: flags.frames_every.unwrap_or(scene.run.frames_every),
            width,
            height,
            out: flags.out.clone().unwrap_or(default_out),
            backend: flags.backend,
            render: !flags.no_render,
            realtime: flags.realtime,
            shadows: flags.shadows,
            animation: scene.run.animation,
        })
    }

    /// The compositing as the command line spells it.
    pub fn compositing_name(&self) -> &'static str {
        super::world_run::compositing_name(self.compositing)
    }

    /// Number of 20 ms frames in the run.
    pub fn frames(&self) -> u64 {
        ((self.seconds / FRAME_S) - 1e-6).ceil().max(1.0) as u64
    }
}

/// The scene's input files (the scene itself and its heightmap), which a run never writes.
pub fn inputs_of(scene: &Scene) -> Vec<PathBuf> {
    let mut v = vec![scene.source.clone()];
    v.extend(scene.terrain.heightmap.clone());
    v.extend(scene.objects.iter().map(|o| o.mesh.clone()));
    v
}

/// Entry point of `granterra run`.
pub fn main(args: RunArgs) -> Result<()> {
    let scene = Scene::load(&args.scene)?;
    let default_out = Path::new("out").join(scene.name());
    let settings = Settings::resolve(&scene, &args.flags, default_out)?;
    let inputs = inputs_of(&scene);
    run_scene(scene, &settings, &inputs)?;
    Ok(())
}

/// Runs a scene to the end and writes every output file; prints where they went.
pub fn run_scene(scene: Scene, s: &Settings, inputs: &[PathBuf]) -> Result<()> {
    if super::world_run::is_world_scene(&scene) {
        return super::world_run::run_world(scene, s, inputs);
    }
    if scene.experiment.is_some() {
        return super::experiment_run::run_experiment(scene, s, inputs);
    }
    let input_refs: Vec<&Path> = inputs.iter().map(PathBuf::as_path).collect();
    let name = scene.name();
    let mut sc = Scenario::new(scene, s.backend)?;
    crate::interrupt::install();
    let out = OutputDir::prepare(&s.out, &input_refs)?;
    let mut csv = MetricsCsv::create(&out.file("metrics.csv"))?;
    let mut log = EventLog::create(&out.file("events.jsonl"))?;
    let mut gpu = if s.render {
        Some(Gpu::new(&sc, s)?)
    } else {
        None
    };
    let adapter = gpu
        .as_ref()
        .map(|g| g.ctx.adapter_name())
        .or(sc.adapter_name())
        .map(str::to_owned);
    log.log(
        &Event::new(0.0, None, "run_started")
            .with("scene", &name)
            .with("backend", sc.backend)
            .with("adapter", &adapter)
            .with("frames", s.frames()),
    )?;

    let frames_dir = if s.render && s.frames_every > 0 {
        Some(out.subdir("frames")?)
    } else {
        None
    };
    let total = s.frames();
    let mut meter = progress::Progress::frames(total, &name);
    let mut rows = Vec::with_capacity(total as usize);
    let mut events = Vec::new();
    let mut frames_written = 0u64;
    let wall = Instant::now();
    for frame in 0..total {
        if crate::interrupt::requested() {
            break;
        }
        let t_frame = Instant::now();
        let step = sc.step(&mut events);
        let mut row = FrameRow {
            frame,
            sim_time_s: sc.time_s(),
            update_ms: step.ms,
            particles_active: step.particles_active,
            patches: step.patches,
            ..Default::default()
        };
        let mut image = None;
        if let Some(g) = &mut gpu {
            let write = frames_dir.is_some() && frame % u64::from(s.frames_every) == 0;
            let (up_ms, upload, render_ms, img) = g.frame(&mut sc, write)?;
            row.update_ms += up_ms;
            row.upload_bytes = upload;
            row.render_ms = render_ms;
            let stats = g.renderer.stats();
            row.triangles = stats.triangles_per_frame;
            row.gpu_bytes = stats.gpu_bytes + g.target.gpu_bytes();
            image = img;
        }
        row.frame_ms = t_frame.elapsed().as_secs_f64() * 1e3;
        // Unpaced: the interval is the frame's work.
        row.interval_ms = row.frame_ms;
        row.rss_bytes = rss_bytes();
        row.heap_bytes = heap_bytes();
        // Writing the PNG is output, not part of the frame's cost.
        if let (Some(img), Some(dir)) = (image, &frames_dir) {
            let p = dir.join(format!("frame_{frame:05}.png"));
            img.save(&p)
                .with_context(|| format!("{}: cannot write the frame", p.display()))?;
            frames_written += 1;
        }
        for e in events.drain(..) {
            log.log(&e)?;
        }
        csv.write_row(&row)?;
        meter.frame_done(row.sim_time_s);
        rows.push(row);
    }
    meter.finish();
    sc.finish(&mut events);
    for e in events.drain(..) {
        log.log(&e)?;
    }
    let wall_s = wall.elapsed().as_secs_f64();

    let mut files: Vec<String> = RUN_FILES.iter().map(|f| (*f).to_owned()).collect();
    write_heightfield(&out, &sc.hf)?;
    let p = out.file("particles_0.ply");
    if sc
        .write_particles(&p)
        .with_context(|| format!("{}: cannot write the particles", p.display()))?
    {
        files.push("particles_0.ply".to_owned());
    }
    let interrupted = crate::interrupt::requested();
    let finished = Event::new(sc.time_s(), None, "run_finished")
        .with("frames", rows.len())
        .with("interrupted", interrupted)
        .with("wall_s", wall_s)
        .with("fault", sc.fault());
    let summary = finish_outputs(
        &out,
        &rows,
        files,
        frames_written,
        log,
        csv,
        finished,
        |summary| {
            summary.scene = name;
            summary.backend = sc.backend.to_owned();
            summary.adapter = adapter;
            summary.rendered = s.render;
            summary.wall_time_s = wall_s;
            summary.interrupted = interrupted;
        },
    )?;
    if interrupted {
        return Err(crate::interrupt::Interrupted::new(summary.frames, out.root()).into());
    }
    if let Some(e) = sc.device_error() {
        bail!(
            "the GPU simulation stopped: {e} (the other outputs are in {}/, without particles)",
            out.root().display()
        );
    }

    println!(
        "{} frames ({:.2} s simulated, {:.1} fps mean{}) written to {}/",
        summary.frames,
        summary.sim_time_s,
        summary.mean_fps,
        match &summary.adapter {
            Some(a) => format!(", {a}"),
            None => String::new(),
        },
        out.root().display()
    );
    Ok(())
}

/// The GPU side of a headless run: device, offscreen target and clipmap renderer.
struct Gpu {
    ctx: GpuContext,
    target: OffscreenTarget,
    renderer: ClipmapRenderer,
}

impl Gpu {
    fn new(sc: &Scenario, s: &Settings) -> Result<Self> {
        let ctx = GpuContext::new(&ContextOptions::default())?;
        let target = OffscreenTarget::new(&ctx, s.width, s.height)
            .with_context(|| format!("--width {} --height {}", s.width, s.height))?;
        let options = ClipmapOptions {
            shadows: s.shadows,
            color_format: OffscreenTarget::COLOR_FORMAT,
            depth_format: OffscreenTarget::DEPTH_FORMAT,
            ..Default::default()
        };
        let renderer = ClipmapRenderer::new(&ctx, &sc.hf, &options)?;
        Ok(Self {
            ctx,
            target,
            renderer,
        })
    }

    /// Updates and renders one frame at the scenario's time, waiting for the GPU; reads the
    /// image back when `read` is set. Returns (update ms, bytes uploaded, render ms, image).
    fn frame(
        &mut self,
        sc: &mut Scenario,
        read: bool,
    ) -> Result<(f64, u64, f64, Option<image::RgbaImage>)> {
        let cam = sc.camera_at(sc.time_s());
        let t0 = Instant::now();
        let up = self
            .renderer
            .update(&self.ctx, &mut sc.hf, &cam, self.target.aspect());
        let update_ms = t0.elapsed().as_secs_f64() * 1e3;
        let t1 = Instant::now();
        let mut enc = self
            .ctx
            .device
            .create_command_encoder(&wgpu::CommandEncoderDescriptor {
                label: Some("headless frame"),
            });
        self.renderer
            .render(&mut enc, &self.target.color_view, &self.target.depth_view);
        self.ctx.queue.submit([enc.finish()]);
        let image = if read {
            Some(self.target.read_rgba(&self.ctx)?)
        } else {
            self.ctx.wait_idle()?;
            None
        };
        self.ctx.check()?;
        let render_ms = t1.elapsed().as_secs_f64() * 1e3;
        Ok((update_ms, up.bytes_uploaded, render_ms, image))
    }
}
