//! `granterra run` for scenes with `[[object]]` or `[[patch]]` tables: a
//! [`granterra_core::world::World`] on the CPU or GPU granular backend, driven one 20 ms frame
//! at a time, with the terrain (the clipmap, fed the heightfield's dirty rectangles), the
//! particle patches and the objects rendered offscreen ([`granterra_gpu::render`]) in the
//! frames it writes (every `--frames-every`; no other frame is drawn), unless `--no-render`.
//!
//! Per frame the loop times the stages and writes one row of `metrics.csv`:
//! - `update_ms`: the world's step (objects, contact prediction, the manager: staging,
//!   settling, stepping, reverting), the read-back of the drawn patches' particles, and the
//!   clipmap's update;
//! - `render_ms`: preparing and recording the passes, submitting, waiting for the GPU and
//!   reading the frame back (0 in frames not written);
//! - `convert_ms`: the conversions inside the step (heightfield to granules and back, object
//!   shells);
//! - `upload_bytes`: granules uploaded to the simulations, texels to the clipmap, particles
//!   and transforms to the renderer.
//!
//! `events.jsonl` is streamed: each frame's events are appended and flushed at the frame's
//! end, so the file is complete (every line a JSON object) up to the last frame even if the
//! process is killed.
//!
//! The rows are not kept in memory: the summary and plots read `metrics.csv` back at the end.
//!
//! At the end: `summary.json` (with the stutter ratio: the worst frame in which a conversion
//! ran over the median frame), `heightfield.npy`/`.json` of the final terrain (dents
//! included), `particles_<patch>.ply` for the patches still live, and `plots/*.png`.

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{Context, Result, bail};
use glam::Vec3;
use granterra_core::granular::{CpuBackend, GranularBackend};
use granterra_core::heightfield::{Heightfield, Rect};
use granterra_core::manager::StateCounts;
use granterra_core::mesh::TriMesh;
use granterra_core::metrics::{
    Event, EventLog, FrameRow, MetricsCsv, PatchCounts, heap_bytes, rss_bytes,
};
use granterra_core::scene::{CameraPose, Scene, frame_terrain};
use granterra_core::world::{ObjectView, PatchView, World, WorldFrame, WorldOptions};
use granterra_gpu::camera::Camera;
use granterra_gpu::clipmap::{ClipmapOptions, ClipmapRenderer};
use granterra_gpu::dem::backend::GpuBackend;
use granterra_gpu::render::{
    Compositing, FrameStats as RenderFrameStats, MeshId, ObjectDraw, ParticleSource, PatchDraw,
    RendererOptions, SceneRenderer,
};
use granterra_gpu::{ContextOptions, GpuContext, OffscreenTarget};

use super::run::Settings;
use super::scenario::Backend;
use crate::output::{OutputDir, RUN_FILES, finish_outputs, write_heightfield, write_particles_ply};
use crate::progress;

/// Whether a scene is run through the world (it has objects or hand-placed patches) rather
/// than as a laboratory set-up of `[[block]]`s or a terrain alone.
pub fn is_world_scene(scene: &Scene) -> bool {
    !scene.objects.is_empty() || !scene.patches.is_empty()
}

/// Colour of each object mesh, by mesh index (wood, then greys).
const MESH_COLOURS: [[f32; 3]; 4] = [
    [0.42, 0.24, 0.11],
    [0.78, 0.74, 0.70],
    [0.30, 0.30, 0.34],
    [0.55, 0.45, 0.30],
];

/// The scene's camera at `t` seconds (the whole terrain from a corner when it gives none).
pub fn camera_at(scene: &Scene, framing: CameraPose, hf: &Heightfield, t: f64) -> Camera {
    let pose = scene.camera.pose_at(t as f32, framing);
    let e = hf.extent();
    let span = e[0].max(e[1]).max(1.0);
    let mut cam = Camera::look_at(pose.eye, pose.target);
    cam.fov_y_deg = scene.camera.fov_deg;
    let far = (4.0 * span + pose.eye.y.abs() * 4.0).max(100.0);
    cam.far = far.max(cam.far.min(far * 2.0));
    cam.near = (cam.far * 2.0e-5).clamp(0.01, 0.5);
    cam
}

/// Patches by state as the metrics count them.
pub fn patch_counts(c: &StateCounts) -> PatchCounts {
    PatchCounts {
        staging: c.staging,
        settling: c.settling,
        fading: c.fading_in,
        active: c.active,
        resting: c.at_rest,
        reverting: c.reverting,
    }
}

/// A world on either backend, so that the loop and the window need not be generic.
pub enum AnyWorld {
    /// On the CPU stepper.
    Cpu(World<CpuBackend>),
    /// On the wgpu compute backend.
    Gpu(World<GpuBackend>),
}

macro_rules! each {
    ($self:expr, $w:ident => $e:expr) => {
        match $self {
            AnyWorld::Cpu($w) => $e,
            AnyWorld::Gpu($w) => $e,
        }
    };
}

impl AnyWorld {
    /// Builds the world of `scene` on `backend` (`auto`: the GPU backend when `ctx` is given
    /// and is a hardware adapter; a software rasteriser steps slower than the CPU stepper);
    /// `ctx` must be given for `gpu`. `realtime`: the frames are paced to wall time (settle
    /// threads then run free of the simulated frames, `WorldOptions::realtime`).
    pub fn new(
        scene: &Scene,
        backend: Backend,
        shrink: f32,
        realtime: bool,
        ctx: Option<&GpuContext>,
    ) -> Result<Self> {
        if !scene.blocks.is_empty() {
            bail!(
                "{}: block: a scene with [[object]] or [[patch]] tables cannot also hold \
                 [[block]]s (laboratory set-ups run on their own)",
                scene.source.display()
            );
        }
        let options = WorldOptions {
            shrink,
            realtime,
            ..Default::default()
        };
        let pool_size = scene.manager.settings.pool.size;
        let build_err = |e: granterra_core::world::WorldError| {
            anyhow::anyhow!("{}: {e}", scene.source.display())
        };
        let use_gpu = match backend {
            Backend::Cpu => false,
            Backend::Gpu => true,
            Backend::Auto => ctx.is_some_and(|c| !c.is_software()),
        };
        if use_gpu {
            let Some(c) = ctx else {
                bail!("--backend gpu: no GPU adapter was opened");
            };
            let pool = (0..pool_size)
                .map(|_| GpuBackend::new(c))
                .collect::<Result<Vec<_>, _>>()
                .context("--backend gpu: cannot create the pooled GPU simulations")?;
            Ok(Self::Gpu(
                World::from_scene(scene, pool, options).map_err(build_err)?,
            ))
        } else {
            let pool = (0..pool_size).map(|_| CpuBackend::new()).collect();
            Ok(Self::Cpu(
                World::from_scene(scene, pool, options).map_err(build_err)?,
            ))
        }
    }

    /// `cpu` or `gpu`.
    pub fn backend(&self) -> &'static str {
        match self {
            Self::Cpu(_) => "cpu",
            Self::Gpu(_) => "gpu",
        }
    }

    /// One 20 ms frame with the camera at `eye`.
    pub fn step(&mut self, eye: Vec3) -> WorldFrame {
        each!(self, w => w.step(eye))
    }

    /// World time, seconds.
    pub fn time_s(&self) -> f64 {
        each!(self, w => w.time_s())
    }

    /// The authoritative heightfield.
    pub fn heightfield(&self) -> &Heightfield {
        each!(self, w => w.heightfield())
    }

    /// Takes the heightfield's dirty rectangles.
    pub fn take_dirty(&mut self) -> Vec<Rect> {
        each!(self, w => w.take_dirty())
    }

    /// The live patches with their particles read back.
    pub fn patch_views(&mut self) -> Vec<PatchView> {
        each!(self, w => w.patch_views())
    }

    /// The objects.
    pub fn objects(&self) -> Vec<ObjectView> {
        each!(self, w => w.objects())
    }

    /// Each object's mesh.
    pub fn meshes(&self) -> &[TriMesh] {
        each!(self, w => w.meshes())
    }

    /// Live patches.
    pub fn live_patches(&self) -> usize {
        each!(self, w => w.manager().patches().len())
    }

    /// Pooled simulations and the bodies and particles each is allocated with.
    pub fn pool(&self) -> (usize, usize, usize) {
        each!(self, w => {
            let (b, p) = w.manager().capacity();
            (w.manager().pool().len(), b, p)
        })
    }

    /// Bytes the pooled simulations hold.
    pub fn sim_bytes(&self) -> u64 {
        each!(self, w => w.manager().pool().iter().map(|b| b.stats().bytes as u64).sum())
    }
}

/// Entry point for world scenes: opens what the backend and the rendering need, builds the
/// world and runs it to the end.
pub fn run_world(scene: Scene, s: &Settings, inputs: &[PathBuf]) -> Result<()> {
    // A device is opened when rendering or when the GPU backend is asked for (or may be used).
    let ctx = if s.render || s.backend != Backend::Cpu {
        match GpuContext::new(&ContextOptions::default()) {
            Ok(c) => Some(c),
            Err(e) if s.backend == Backend::Auto && !s.render => {
                eprintln!("note: no GPU adapter ({e}); the CPU backend runs the simulations");
                None
            }
            Err(e) => {
                return Err(anyhow::Error::new(e).context(if s.render {
                    "rendering needs a GPU adapter (--no-render runs without one)"
                } else {
                    "--backend gpu: cannot open a GPU adapter"
                }));
            }
        }
    } else {
        None
    };
    let world = AnyWorld::new(&scene, s.backend, s.shrink, s.realtime, ctx.as_ref())?;
    drive(scene, world, ctx, s, inputs)
}

/// The frame loop and the outputs.
fn drive(
    scene: Scene,
    mut world: AnyWorld,
    ctx: Option<GpuContext>,
    s: &Settings,
    inputs: &[PathBuf],
) -> Result<()> {
    let input_refs: Vec<&Path> = inputs.iter().map(PathBuf::as_path).collect();
    let name = scene.name();
    let backend = world.backend();
    let out = OutputDir::prepare(&s.out, &input_refs)?;
    let mut csv = MetricsCsv::create(&out.file("metrics.csv"))?;
    let mut log = EventLog::create(&out.file("events.jsonl"))?;
    let framing = frame_terrain(world.heightfield());
    let mut gpu = match (s.render, ctx) {
        (true, Some(c)) => Some(WorldGpu::new(c, &world, s)?),
        _ => None,
    };
    let adapter = gpu.as_ref().map(|g| g.ctx.adapter_name().to_owned());
    let (pool_size, bodies, particles) = world.pool();
    log.log(
        &Event::new(0.0, None, "run_started")
            .with("scene", &name)
            .with("backend", backend)
            .with("adapter", &adapter)
            .with("frames", s.frames())
            .with("shrink", s.shrink)
            .with("pool_size", pool_size)
            .with("pool_capacity_bodies", bodies)
            .with("pool_capacity_particles", particles)
            .with("compositing", s.render.then_some(s.compositing_name())),
    )?;
    log.flush()?;
    let frames_dir = if gpu.is_some() && s.frames_every > 0 {
        Some(out.subdir("frames")?)
    } else {
        None
    };
    let total = s.frames();
    let mut meter = progress::Progress::frames(total, &name);
    // The rows go to metrics.csv only and are read back at the end, so a long run's memory
    // does not grow with its frames.
    let mut frames_written = 0u64;
    // GPU memory of the renderer as of the last drawn frame.
    let mut render_bytes = 0u64;
    let mut animation: Option<Animation> = None;
    let wall = Instant::now();
    crate::interrupt::install();
    for frame in 0..total {
        if crate::interrupt::requested() {
            break;
        }
        let t_frame = Instant::now();
        // The camera of the frame's start drives the scale of the patches requested in it.
        let cam = camera_at(&scene, framing, world.heightfield(), world.time_s());
        let t_update = Instant::now();
        let wf: WorldFrame = world.step(cam.eye);
        let step_ms = t_update.elapsed().as_secs_f64() * 1e3;
        let mut row = FrameRow {
            frame,
            sim_time_s: wf.time_s,
            update_ms: step_ms,
            convert_ms: wf.convert_ms,
            upload_bytes: wf.upload_bytes as u64,
            patches: patch_counts(&wf.report.counts),
            particles_active: wf.particles_active as u64,
            particles_drawn: wf.particles_drawn as u64,
            objects: wf.objects as u64,
            sim_bytes: world.sim_bytes(),
            patch_frames_owed: u64::from(wf.report.step.frames_owed),
            patch_frames_skipped: u64::from(wf.report.step.frames_skipped),
            patch_frames_stepped: u64::from(wf.report.step.patch_frames),
            history_overflow: wf.report.step.history_overflow,
            contact_passes: wf.report.step.contact_passes,
            ..Default::default()
        };
        // Streamed: each frame's events reach the file at the frame's end, so a run that
        // is killed keeps every event up to its last frame.
        for e in &wf.events {
            log.log(e)?;
        }
        if !wf.events.is_empty() {
            log.flush()?;
        }
        let mut image = None;
        // A frame is drawn only where it is written (a PNG or a frame of the animation):
        // headless, the simulation sets the pace, not the rasteriser.
        let write = frames_dir.is_some() && frame % u64::from(s.frames_every.max(1)) == 0;
        let animate = gpu.is_some() && s.animation.is_some_and(|a| a.takes(frame, wf.time_s));
        match &mut gpu {
            Some(g) if write || animate => {
                let cam = camera_at(&scene, framing, world.heightfield(), wf.time_s);
                let f = g.frame(&mut world, &cam)?;
                row.update_ms += f.update_ms;
                row.render_ms = f.render_ms;
                row.upload_bytes += f.upload_bytes;
                row.particles_drawn = f.particles_drawn;
                row.triangles = f.triangles;
                render_bytes = f.gpu_bytes;
                image = Some(f.image);
            }
            _ => {}
        }
        row.gpu_bytes = render_bytes + if backend == "gpu" { row.sim_bytes } else { 0 };
        // A patch leased, adopted or returned frees what it held: its pages go back (part of
        // the frame's cost).
        if wf.events.iter().any(|e| e.kind == "patch_transition") {
            crate::release_free_pages();
        }
        row.frame_ms = t_frame.elapsed().as_secs_f64() * 1e3;
        row.rss_bytes = rss_bytes();
        row.heap_bytes = heap_bytes();
        // Writing the PNG and the animation is output, not part of the frame's cost.
        if let (true, Some(img), Some(a)) = (animate, &image, &s.animation) {
            if animation.is_none() {
                animation = Some(Animation::create(&out.file(ANIMATION_FILE), a)?);
            }
            if let Some(anim) = &mut animation {
                anim.push(img)?;
            }
        }
        if let (true, Some(img), Some(dir)) = (write, image, &frames_dir) {
            let p = dir.join(format!("frame_{frame:05}.png"));
            img.save(&p)
                .with_context(|| format!("{}: cannot write the frame", p.display()))?;
            frames_written += 1;
        }
        // The interval: the frame's work and its wait for the next 20 ms tick (writing a PNG
        // shortens the wait, it is not counted).
        row.interval_ms = row.frame_ms;
        if s.realtime {
            let frame = std::time::Duration::from_secs_f32(granterra_core::granular::FRAME_DT);
            if let Some(rest) = frame.checked_sub(t_frame.elapsed()) {
                let t_wait = Instant::now();
                std::thread::sleep(rest);
                row.interval_ms += t_wait.elapsed().as_secs_f64() * 1e3;
            }
        }
        csv.write_row(&row)?;
        meter.frame_done(row.sim_time_s);
    }
    meter.finish();
    let wall_s = wall.elapsed().as_secs_f64();
    let rows = csv.read_back()?;

    let mut files: Vec<String> = RUN_FILES.iter().map(|f| (*f).to_owned()).collect();
    if let Some(a) = animation {
        files.push(format!("{ANIMATION_FILE} ({} frames)", a.frames));
        // Dropping the encoder writes the GIF's trailer.
        drop(a);
    }
    write_heightfield(&out, world.heightfield())?;
    for v in world.patch_views() {
        let file = format!("particles_{}.ply", v.id.0);
        let world_m: Vec<[f32; 3]> = v
            .positions
            .iter()
            .map(|p| (v.origin_m + v.particle_scale_m * Vec3::from(*p)).to_array())
            .collect();
        let comments = [
            format!("patch {} state {:?}", v.id.0, v.state),
            format!(
                "patch rect_min_m {} {} rect_max_m {} {} particle_scale_m {}",
                v.rect_min_m[0],
                v.rect_min_m[1],
                v.rect_max_m[0],
                v.rect_max_m[1],
                v.particle_scale_m
            ),
            format!("object_particles {} (the last ones)", v.object_particles),
        ];
        write_particles_ply(
            &out.file(&file),
            &world_m,
            &v.body_ids,
            v.particle_scale_m,
            &comments,
        )?;
        files.push(file);
    }
    let interrupted = crate::interrupt::requested();
    let finished = Event::new(world.time_s(), None, "run_finished")
        .with("frames", rows.len())
        .with("interrupted", interrupted)
        .with("wall_s", wall_s)
        .with("objects", world.objects().len())
        .with("patches_live", world.live_patches());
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
            summary.backend = backend.to_owned();
            summary.adapter = adapter;
            summary.rendered = gpu.is_some();
            summary.wall_time_s = wall_s;
            summary.shrink = Some(s.shrink);
            summary.compositing = gpu.is_some().then(|| s.compositing_name().to_owned());
            summary.interrupted = interrupted;
        },
    )?;
    if interrupted {
        return Err(crate::interrupt::Interrupted::new(summary.frames, out.root()).into());
    }

    println!(
        "{} frames ({:.2} s simulated, {:.1} fps median, stutter ratio {}{} (local {}, \
         work {}, conversion's own {}), {} particles at most{}, {} backend{}) written to {}/",
        summary.frames,
        summary.sim_time_s,
        summary.median_fps,
        summary
            .stutter_ratio
            .map_or("none (no conversion)".to_owned(), |r| format!("{r:.2}")),
        match (s.realtime, summary.stutter_ratio_paced) {
            (true, Some(r)) => format!(", paced {r:.2}"),
            _ => String::new(),
        },
        summary
            .stutter_ratio_local
            .map_or("none".to_owned(), |r| format!("{r:.2}")),
        summary
            .work_ratio
            .map_or("none".to_owned(), |r| format!("{r:.2}")),
        summary
            .conversion_cost_ratio
            .map_or("none".to_owned(), |r| format!("{r:.2}")),
        summary.particles_peak,
        if summary.patch_frames_skipped > 0 {
            let kept = summary.patch_frames_stepped as f64
                / (summary.patch_frames_stepped + summary.patch_frames_skipped) as f64;
            format!(
                ", {} patch frames skipped under the step budget ({:.0}% kept)",
                summary.patch_frames_skipped,
                kept * 100.0
            )
        } else {
            String::new()
        },
        backend,
        match &summary.adapter {
            Some(a) => format!(", {a}"),
            None => String::new(),
        },
        out.root().display()
    );
    // What a newcomer looks at first, then the rest.
    let mut files = summary.files.clone();
    files.sort_by_key(|f| !(f.starts_with(ANIMATION_FILE) || f.starts_with("frames/")));
    println!("  {}", files.join(", "));
    Ok(())
}

/// The animated GIF of `[run.animation]`, in the output folder.
pub const ANIMATION_FILE: &str = "animation.gif";

/// An animated GIF being written, one frame at a time (scaled to the animation's width).
struct Animation {
    path: PathBuf,
    encoder: image::codecs::gif::GifEncoder<std::io::BufWriter<std::fs::File>>,
    width: u32,
    delay: image::Delay,
    frames: u64,
}

impl Animation {
    fn create(path: &Path, spec: &granterra_core::scene::AnimationSpec) -> Result<Self> {
        let file = std::fs::File::create(path)
            .with_context(|| format!("{}: cannot write the animation", path.display()))?;
        // Speed 10 of 1-30: NeuQuant palettes a few times faster than the best quality.
        let mut encoder =
            image::codecs::gif::GifEncoder::new_with_speed(std::io::BufWriter::new(file), 10);
        encoder
            .set_repeat(image::codecs::gif::Repeat::Infinite)
            .with_context(|| format!("{}: cannot write the animation", path.display()))?;
        Ok(Self {
            path: path.to_path_buf(),
            encoder,
            width: spec.width,
            delay: image::Delay::from_numer_denom_ms(spec.delay_ms, 1),
            frames: 0,
        })
    }

    /// Appends `img`, scaled to the animation's width.
    fn push(&mut self, img: &image::RgbaImage) -> Result<()> {
        let h = (u64::from(img.height()) * u64::from(self.width) / u64::from(img.width().max(1)))
            .max(1) as u32;
        let small =
            image::imageops::resize(img, self.width, h, image::imageops::FilterType::Triangle);
        self.encoder
            .encode_frame(image::Frame::from_parts(small, 0, 0, self.delay))
            .with_context(|| format!("{}: cannot write the animation", self.path.display()))?;
        self.frames += 1;
        Ok(())
    }
}

/// What one rendered frame did.
struct GpuFrame {
    update_ms: f64,
    render_ms: f64,
    upload_bytes: u64,
    particles_drawn: u64,
    triangles: u64,
    gpu_bytes: u64,
    image: image::RgbaImage,
}

/// What a world adds to a clipmap's terrain: a mirror of the world's heightfield (kept current
/// from its dirty rectangles, for the clipmap's update), the scene renderer of particles and
/// objects, and the object meshes uploaded once. Used by the headless run and the window.
pub struct WorldLayer {
    /// The heightfield the clipmap follows.
    pub mirror: Heightfield,
    /// Particles and objects, composited with the terrain.
    pub scene: SceneRenderer,
    meshes: Vec<MeshId>,
}

impl WorldLayer {
    /// The layer for `world` drawn with `clipmap` (built over the same heightfield).
    pub fn new(
        ctx: &GpuContext,
        clipmap: &ClipmapRenderer,
        world: &AnyWorld,
        compositing: Compositing,
    ) -> Result<Self> {
        let mut mirror = world.heightfield().clone();
        mirror.take_dirty();
        let mut scene = SceneRenderer::new(
            ctx,
            clipmap,
            &RendererOptions {
                compositing,
                ..Default::default()
            },
        )?;
        let mut meshes = Vec::new();
        for (i, m) in world.meshes().iter().enumerate() {
            meshes.push(scene.add_mesh(ctx, m, MESH_COLOURS[i % MESH_COLOURS.len()])?);
        }
        Ok(Self {
            mirror,
            scene,
            meshes,
        })
    }

    /// Copies the rectangles the world edited into the mirror (marking them dirty for the
    /// clipmap).
    pub fn sync_terrain(&mut self, world: &mut AnyWorld) -> Result<()> {
        for r in world.take_dirty() {
            let h = world.heightfield().read_region(r)?;
            self.mirror.write_region(r, &h)?;
        }
        Ok(())
    }

    /// Reads the drawn patches back and hands them and the objects to the scene renderer
    /// (after the clipmap's update). Returns the read-back time (ms) and the renderer's stats.
    pub fn prepare(
        &mut self,
        ctx: &GpuContext,
        clipmap: &ClipmapRenderer,
        world: &mut AnyWorld,
    ) -> Result<(f64, RenderFrameStats)> {
        let t = Instant::now();
        let views = world.patch_views();
        let objects = world.objects();
        let read_ms = t.elapsed().as_secs_f64() * 1e3;
        let max_patches = self.scene.options().max_patches;
        let draws: Vec<PatchDraw<'_>> = views
            .iter()
            .filter(|v| v.alpha > 0.0 && !v.positions.is_empty())
            .take(max_patches)
            .map(|v| PatchDraw {
                key: v.id.0,
                origin_m: v.origin_m,
                particle_scale_m: v.particle_scale_m,
                alpha: v.alpha,
                rect_min_m: v.rect_min_m,
                rect_max_m: v.rect_max_m,
                particles: ParticleSource::Cpu {
                    positions: &v.positions,
                    body_ids: &v.body_ids,
                },
            })
            .collect();
        let max_objects = self.scene.options().max_objects;
        let object_draws: Vec<ObjectDraw> = objects
            .iter()
            .filter_map(|o| {
                Some(ObjectDraw {
                    mesh: *self.meshes.get(o.mesh)?,
                    transform: o.transform,
                })
            })
            .take(max_objects)
            .collect();
        let stats = self.scene.prepare(ctx, clipmap, &draws, &object_draws)?;
        Ok((read_ms, stats))
    }
}

/// The rendering side of a headless world run: the device, an offscreen target, the clipmap
/// and the world's layer.
struct WorldGpu {
    ctx: GpuContext,
    target: OffscreenTarget,
    clipmap: ClipmapRenderer,
    layer: WorldLayer,
}

impl WorldGpu {
    fn new(ctx: GpuContext, world: &AnyWorld, s: &Settings) -> Result<Self> {
        let target = OffscreenTarget::new(&ctx, s.width, s.height)
            .with_context(|| format!("--width {} --height {}", s.width, s.height))?;
        let options = ClipmapOptions {
            shadows: s.shadows,
            color_format: OffscreenTarget::COLOR_FORMAT,
            depth_format: OffscreenTarget::DEPTH_FORMAT,
            ..Default::default()
        };
        let clipmap = ClipmapRenderer::new(&ctx, world.heightfield(), &options)?;
        let layer = WorldLayer::new(&ctx, &clipmap, world, s.compositing)?;
        Ok(Self {
            ctx,
            target,
            clipmap,
            layer,
        })
    }

    /// Brings the terrain up to date, draws the frame and reads its image back.
    fn frame(&mut self, world: &mut AnyWorld, cam: &Camera) -> Result<GpuFrame> {
        let t0 = Instant::now();
        self.layer.sync_terrain(world)?;
        let up = self
            .clipmap
            .update(&self.ctx, &mut self.layer.mirror, cam, self.target.aspect());
        let update_ms = t0.elapsed().as_secs_f64() * 1e3;
        let t1 = Instant::now();
        let (read_ms, stats) = self.layer.prepare(&self.ctx, &self.clipmap, world)?;
        let mut enc = self
            .ctx
            .device
            .create_command_encoder(&wgpu::CommandEncoderDescriptor {
                label: Some("world frame"),
            });
        self.layer.scene.render(
            &mut enc,
            &self.clipmap,
            &self.target.color_view,
            &self.target.depth_view,
        );
        self.ctx.queue.submit([enc.finish()]);
        let image = self.target.read_rgba(&self.ctx)?;
        self.ctx.check()?;
        // The particles' read-back is update work, not drawing.
        let render_ms = t1.elapsed().as_secs_f64() * 1e3 - read_ms;
        let cstats = self.clipmap.stats();
        Ok(GpuFrame {
            update_ms: update_ms + read_ms,
            render_ms,
            upload_bytes: up.bytes_uploaded + stats.upload_bytes,
            particles_drawn: stats.particles_drawn,
            triangles: cstats.triangles_per_frame,
            gpu_bytes: cstats.gpu_bytes + self.target.gpu_bytes() + self.layer.scene.gpu_bytes(),
            image,
        })
    }
}

/// The name of a compositing as the command line spells it.
pub fn compositing_name(c: Compositing) -> &'static str {
    match c {
        Compositing::Paper => "paper",
        Compositing::Masked => "masked",
    }
}
