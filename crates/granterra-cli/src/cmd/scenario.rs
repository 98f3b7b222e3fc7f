//! A scene brought to life: its heightfield, its laboratory simulation (when it has blocks) and
//! its camera over time. The headless run and the window drive the same [`Scenario`].

use std::io::Write;
use std::path::Path;
use std::time::Instant;

use anyhow::{Context, Result};
use granterra_core::granular::{FrameStats, GranularError, Ground, LabEvent, LabSim, SimConfig};
use granterra_core::heightfield::Heightfield;
use granterra_core::metrics::{Event, PatchCounts};
use granterra_core::scene::{CameraPose, Scene, frame_terrain};
use granterra_gpu::camera::Camera;
use granterra_gpu::dem::layout::{STATE_AT_REST, STATE_FAULTED};
use granterra_gpu::dem::{DemError, GpuDemSim, bench::lab_chunk};
use granterra_gpu::{ContextOptions, GpuContext};

/// Seconds per frame as an exact decimal (the granular model's `FRAME_DT` is its `f32`).
pub const FRAME_S: f64 = 0.02;

/// Which backend steps the granular simulation.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, clap::ValueEnum)]
pub enum Backend {
    /// The GPU backend where a hardware adapter is available, else the CPU stepper (a
    /// software rasteriser such as lavapipe is slower than the CPU stepper).
    #[default]
    Auto,
    /// The deterministic CPU reference stepper.
    Cpu,
    /// The wgpu compute backend.
    Gpu,
}

/// One frame's outcome of the simulation side.
#[derive(Debug, Clone, Copy, Default)]
pub struct StepOutcome {
    /// Wall time of the step, milliseconds.
    pub ms: f64,
    /// Particles stepped this frame.
    pub particles_active: u64,
    /// Patches by state.
    pub patches: PatchCounts,
}

/// Environment variable naming a frame at whose start the GPU simulation destroys its device
/// (fault injection for the end-to-end tests of a device lost mid-run; unset in normal use).
pub const LOSE_DEVICE_ENV: &str = "GRANTERRA_TEST_LOSE_DEVICE_AT_FRAME";

/// A running scene.
pub struct Scenario {
    /// The scene.
    pub scene: Scene,
    /// The terrain.
    pub hf: Heightfield,
    /// The laboratory simulation of the scene's blocks, on the CPU stepper.
    pub lab: Option<LabSim>,
    /// The same laboratory set-up on the GPU backend (`--backend gpu`, or `auto` with an
    /// adapter); `lab` is then `None`.
    gpu: Option<GpuLab>,
    /// The backend name recorded in summaries (`cpu`, `gpu`, or `none` when nothing is
    /// simulated).
    pub backend: &'static str,
    /// Frames stepped.
    pub frame: u64,
    framing: CameraPose,
    fault: Option<String>,
    device_error: Option<String>,
}

/// A laboratory set-up uploaded to a [`GpuDemSim`]: its statistics arrive a frame or two late
/// (rest events carry the frame they happened in), and particles are read back only for the
/// PLY at the end.
struct GpuLab {
    ctx: GpuContext,
    sim: GpuDemSim,
    config: SimConfig,
    /// Body of each particle, for the PLY (from the set-up; the upload keeps the order).
    body_of: Vec<u32>,
    /// Newest statistics frame looked at, and whether the patch was at rest in it.
    seen_frame: u64,
    was_at_rest: bool,
    events: Vec<LabEvent>,
    lose_device_at: Option<u64>,
}

impl GpuLab {
    /// Uploads the CPU set-up's bodies to a new GPU simulation of the same configuration.
    fn new(ctx: GpuContext, lab: &LabSim) -> Result<Self, DemError> {
        let config = lab.sim().config().clone();
        let mut sim = GpuDemSim::new(&ctx, &config)?;
        sim.upload(&lab_chunk(lab))?;
        let body_of = lab.sim().state().particles.body.clone();
        debug_assert_eq!(body_of.len(), sim.particles());
        let lose_device_at = std::env::var(LOSE_DEVICE_ENV)
            .ok()
            .and_then(|v| v.trim().parse().ok());
        Ok(Self {
            ctx,
            sim,
            config,
            body_of,
            seen_frame: 0,
            was_at_rest: false,
            events: Vec::new(),
            lose_device_at,
        })
    }

    /// Records a rest event for each newly arrived statistics frame that finds the patch at rest
    /// after it was not.
    fn note_stats(&mut self) {
        let Some((f, s)) = self.sim.latest_stats() else {
            return;
        };
        if f <= self.seen_frame {
            return;
        }
        self.seen_frame = f;
        let at_rest = s.state == STATE_AT_REST;
        if at_rest && !self.was_at_rest {
            self.events.push(LabEvent {
                time_s: f as f64 * FRAME_S,
                frame: f,
                patch: 0,
                kind: "rest".into(),
                detail: String::new(),
            });
        }
        if s.state != STATE_FAULTED {
            self.was_at_rest = at_rest;
        }
    }

    fn fault_event(&mut self, detail: String) {
        let f = self.sim.frame();
        self.events.push(LabEvent {
            time_s: f as f64 * FRAME_S,
            frame: f,
            patch: 0,
            kind: "fault".into(),
            detail,
        });
    }

    fn step_frame(&mut self) -> Result<FrameStats, DemError> {
        if self.lose_device_at == Some(self.sim.frame() + 1) {
            self.ctx.device.destroy();
        }
        let r = self.sim.step_frame();
        self.note_stats();
        r
    }

    /// Waits for the queue and takes the statistics still in flight (their rest events).
    fn finish(&mut self) -> Result<(), DemError> {
        let r = self.sim.sync().map(|_| ());
        self.note_stats();
        r
    }

    /// Reads the particles back (blocking) and writes them as [`LabSim::write_ply`] does.
    fn write_ply(&self, path: &Path) -> Result<()> {
        let mut pos = Vec::new();
        self.sim.read_positions(&mut pos)?;
        let io = |e: std::io::Error| GranularError::Io {
            path: path.display().to_string(),
            message: e.to_string(),
        };
        let f = std::fs::File::create(path).map_err(io)?;
        let mut w = std::io::BufWriter::new(f);
        write!(
            w,
            "ply\nformat ascii 1.0\ncomment granterra particles, world metres, diameter {} m\nelement vertex {}\nproperty float x\nproperty float y\nproperty float z\nproperty uint body\nend_header\n",
            self.config.particle_scale_m,
            pos.len()
        )
        .map_err(io)?;
        let (o, s) = (self.config.origin_m, self.config.particle_scale_m);
        for (i, p) in pos.iter().enumerate() {
            let x = o + glam::Vec3::from(*p) * s;
            let body = self.body_of.get(i).copied().unwrap_or(u32::MAX);
            writeln!(w, "{} {} {} {}", x.x, x.y, x.z, body).map_err(io)?;
        }
        w.flush().map_err(io)?;
        Ok(())
    }
}

/// Whether the scene names its terrain (a heightmap or a generator).
fn has_terrain(scene: &Scene) -> bool {
    scene.terrain.heightmap.is_some() || scene.terrain.generate.is_some()
}

/// Horizontal bounds of the blocks, `(min_xz, max_xz)`, grown so piles can spread.
fn lab_bounds(scene: &Scene) -> ([f32; 2], [f32; 2]) {
    use granterra_core::granular::BlockSpec;
    let (mut lo, mut hi) = ([f32::INFINITY; 2], [f32::NEG_INFINITY; 2]);
    let mut top: f32 = 0.0;
    for b in &scene.blocks {
        let (a, c, h) = match b {
            BlockSpec::Box { min, max, .. } => {
                ([min[0], min[2]], [max[0], max[2]], max[1] - min[1])
            }
            BlockSpec::Cylinder {
                center,
                radius_m,
                height_m,
                ..
            } => (
                [center[0] - radius_m, center[1] - radius_m],
                [center[0] + radius_m, center[1] + radius_m],
                *height_m,
            ),
        };
        for k in 0..2 {
            lo[k] = lo[k].min(a[k]);
            hi[k] = hi[k].max(c[k]);
        }
        top = top.max(h);
    }
    let size = (hi[0] - lo[0]).max(hi[1] - lo[1]);
    let pad = (2.0 * top).max(0.5 * size);
    ([lo[0] - pad, lo[1] - pad], [hi[0] + pad, hi[1] + pad])
}

impl Scenario {
    /// Builds the terrain and, for a scene with blocks, the simulation on `backend`: `cpu` the
    /// reference stepper, `gpu` the wgpu backend (an error without an adapter), `auto` the GPU
    /// where an adapter exists and the set-up fits its limits, else the CPU.
    pub fn new(scene: Scene, backend: Backend) -> Result<Self> {
        let simulate = !scene.blocks.is_empty();
        let (hf, lab) = if simulate {
            let material = &scene.material;
            let seed = scene.run.seed;
            if has_terrain(&scene) {
                let hf = scene.build_heightfield()?;
                let ground = Ground::heightfield(hf.clone());
                let lab = LabSim::new(&scene.blocks, material, ground, seed)
                    .map_err(|e| scene.granular_error(e))?;
                (hf, Some(lab))
            } else {
                // A laboratory set-up on a flat floor at height 0 around the blocks.
                let (lo, hi) = lab_bounds(&scene);
                let ground = Ground::flat(0.0, lo, hi);
                let lab = LabSim::new(&scene.blocks, material, ground, seed)
                    .map_err(|e| scene.granular_error(e))?;
                let extent = (hi[0] - lo[0]).max(hi[1] - lo[1]);
                let cell = (extent / 256.0).max(scene.blocks[0].particle_scale_m());
                let nx = ((hi[0] - lo[0]) / cell).ceil() as usize + 1;
                let nz = ((hi[1] - lo[1]) / cell).ceil() as usize + 1;
                let mut hf = Heightfield::new(nx.max(2), nz.max(2), cell)?;
                hf.set_origin(lo);
                (hf, Some(lab))
            }
        } else {
            (scene.build_heightfield()?, None)
        };
        let (lab, gpu) = match (lab, backend) {
            (None, _) => (None, None),
            (Some(lab), Backend::Cpu) => (Some(lab), None),
            (Some(lab), Backend::Gpu) => {
                let ctx = GpuContext::new(&ContextOptions::default())
                    .context("--backend gpu: cannot open a GPU adapter")?;
                let g = GpuLab::new(ctx, &lab).map_err(|e| {
                    anyhow::anyhow!("--backend gpu: {}: {e}", scene.source.display())
                })?;
                (None, Some(g))
            }
            (Some(lab), Backend::Auto) => {
                // A software rasteriser (lavapipe) steps the granules far slower than the CPU
                // stepper: `auto` takes the GPU only where the adapter is hardware.
                let hardware = GpuContext::new(&ContextOptions::default())
                    .ok()
                    .filter(|ctx| !ctx.is_software());
                match hardware.map(|ctx| GpuLab::new(ctx, &lab)) {
                    Some(Ok(g)) => (None, Some(g)),
                    _ => (Some(lab), None),
                }
            }
        };
        let framing = frame_terrain(&hf);
        Ok(Self {
            backend: match (&lab, &gpu) {
                (Some(_), _) => "cpu",
                (None, Some(_)) => "gpu",
                (None, None) => "none",
            },
            lab,
            gpu,
            scene,
            hf,
            frame: 0,
            framing,
            fault: None,
            device_error: None,
        })
    }

    /// The adapter the simulation runs on (`None` on the CPU stepper).
    pub fn adapter_name(&self) -> Option<&str> {
        self.gpu.as_ref().map(|g| g.ctx.adapter_name())
    }

    /// Simulated time at the start of the next frame, seconds.
    pub fn time_s(&self) -> f64 {
        self.frame as f64 * FRAME_S
    }

    /// The scene's camera at `t` seconds (the whole terrain from a corner when it gives none).
    pub fn camera_at(&self, t: f64) -> Camera {
        let pose = self.scene.camera.pose_at(t as f32, self.framing);
        let span = {
            let e = self.hf.extent();
            e[0].max(e[1]).max(1.0)
        };
        let mut cam = Camera::look_at(pose.eye, pose.target);
        cam.fov_y_deg = self.scene.camera.fov_deg;
        let far = (4.0 * span + pose.eye.y.abs() * 4.0).max(100.0);
        cam.far = far.max(cam.far.min(far * 2.0));
        cam.near = (cam.far * 2.0e-5).clamp(0.01, 1.0);
        cam
    }

    /// Advances one 20 ms frame of simulation. A simulation fault stops the simulation (it is
    /// logged as an event and reported once on stderr); the run goes on.
    pub fn step(&mut self, events: &mut Vec<Event>) -> StepOutcome {
        self.frame += 1;
        if self.fault.is_some() {
            return StepOutcome::default();
        }
        if self.gpu.is_some() {
            return self.step_gpu(events);
        }
        let Some(lab) = &mut self.lab else {
            return StepOutcome::default();
        };
        let t0 = Instant::now();
        let result = lab.step_frame();
        let ms = t0.elapsed().as_secs_f64() * 1e3;
        events.extend(lab.take_events().into_iter().map(lab_event));
        match result {
            Ok(st) => outcome(&st, ms),
            Err(e) => {
                eprintln!(
                    "warning: the simulation stopped at {:.2} s: {e}",
                    self.time_s()
                );
                self.fault = Some(e.to_string());
                StepOutcome {
                    ms,
                    ..Default::default()
                }
            }
        }
    }

    /// One frame on the GPU: encoded and submitted without waiting; the statistics in the
    /// outcome are the newest that have arrived.
    fn step_gpu(&mut self, events: &mut Vec<Event>) -> StepOutcome {
        let t_s = self.time_s();
        let Some(g) = &mut self.gpu else {
            return StepOutcome::default();
        };
        let t0 = Instant::now();
        let result = g.step_frame();
        let ms = t0.elapsed().as_secs_f64() * 1e3;
        let out = match result {
            Ok(st) => outcome(&st, ms),
            Err(e) => {
                self.gpu_failed(e, t_s);
                StepOutcome {
                    ms,
                    ..Default::default()
                }
            }
        };
        if let Some(g) = &mut self.gpu {
            events.extend(g.events.drain(..).map(lab_event));
        }
        out
    }

    /// Records a GPU simulation error: a fault of the model (as the CPU stepper reports it) or
    /// a device error, which [`Scenario::device_error`] then returns.
    fn gpu_failed(&mut self, e: DemError, t_s: f64) {
        let Some(g) = &mut self.gpu else {
            return;
        };
        let msg = e.to_string();
        match e {
            DemError::Granular(GranularError::Faulted(_)) => {}
            DemError::Granular(_) => g.fault_event(msg.clone()),
            DemError::Gpu(_) | DemError::Limit { .. } => {
                g.fault_event(format!("device: {msg}"));
                self.device_error = Some(msg.clone());
            }
        }
        eprintln!("warning: the simulation stopped at {t_s:.2} s: {msg}");
        self.fault = Some(msg);
    }

    /// At the end of a run: waits for the GPU's statistics still in flight and adds the events
    /// they carry (a rest in the last frames). Nothing to do on the CPU.
    pub fn finish(&mut self, events: &mut Vec<Event>) {
        let t_s = self.time_s();
        let Some(g) = &mut self.gpu else {
            return;
        };
        if self.device_error.is_none() {
            if let Err(e) = g.finish() {
                if self.fault.is_none() || matches!(e, DemError::Gpu(_)) {
                    self.gpu_failed(e, t_s);
                }
            }
        }
        if let Some(g) = &mut self.gpu {
            events.extend(g.events.drain(..).map(lab_event));
        }
    }

    /// Writes the particles as an ASCII PLY (world metres and body id), reading them back from
    /// the GPU; returns false when nothing is simulated or the device was lost.
    pub fn write_particles(&self, path: &Path) -> Result<bool> {
        let written = match (&self.lab, &self.gpu) {
            (Some(lab), _) => {
                lab.write_ply(path)?;
                true
            }
            (None, Some(g)) if self.device_error.is_none() => {
                g.write_ply(path)?;
                true
            }
            _ => false,
        };
        Ok(written)
    }

    /// The fault that stopped the simulation, if any.
    pub fn fault(&self) -> Option<&str> {
        self.fault.as_deref()
    }

    /// The device error that stopped the GPU simulation, if any (the run then fails after
    /// writing its other outputs).
    pub fn device_error(&self) -> Option<&str> {
        self.device_error.as_deref()
    }
}

fn outcome(st: &FrameStats, ms: f64) -> StepOutcome {
    let stepping = st.substeps > 0;
    StepOutcome {
        ms,
        particles_active: if stepping { st.particles as u64 } else { 0 },
        patches: PatchCounts {
            active: u32::from(stepping),
            resting: u32::from(!stepping),
            ..Default::default()
        },
    }
}

/// A laboratory event as a line of `events.jsonl`.
pub fn lab_event(e: LabEvent) -> Event {
    let mut ev = Event::new(
        e.time_s,
        Some(u64::from(e.patch)),
        format!("patch_{}", e.kind),
    )
    .with("frame", e.frame);
    if !e.detail.is_empty() {
        ev = ev.with("detail", e.detail);
    }
    ev
}
