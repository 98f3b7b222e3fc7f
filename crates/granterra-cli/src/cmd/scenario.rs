//! A scene brought to life: its heightfield, its laboratory simulation (when it has blocks) and
//! its camera over time. The headless run and the window drive the same [`Scenario`].

use std::time::Instant;

use anyhow::{Result, bail};
use granterra_core::granular::{FrameStats, Ground, LabEvent, LabSim};
use granterra_core::heightfield::Heightfield;
use granterra_core::metrics::{Event, PatchCounts};
use granterra_core::scene::{CameraPose, Scene, frame_terrain};
use granterra_gpu::camera::Camera;

/// Seconds per frame as an exact decimal (the granular model's `FRAME_DT` is its `f32`).
pub const FRAME_S: f64 = 0.02;

/// Which backend steps the granular simulation.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, clap::ValueEnum)]
pub enum Backend {
    /// The GPU backend where one is available, else the CPU stepper.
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

/// A running scene.
pub struct Scenario {
    /// The scene.
    pub scene: Scene,
    /// The terrain.
    pub hf: Heightfield,
    /// The laboratory simulation of the scene's blocks.
    pub lab: Option<LabSim>,
    /// The backend name recorded in summaries (`cpu`, or `none` when nothing is simulated).
    pub backend: &'static str,
    /// Frames stepped.
    pub frame: u64,
    framing: CameraPose,
    fault: Option<String>,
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
    /// Builds the terrain and, for a scene with blocks, the simulation. `backend` must be
    /// available: the GPU granular backend is not built yet, so `gpu` is refused for a scene
    /// that simulates anything.
    pub fn new(scene: Scene, backend: Backend) -> Result<Self> {
        let simulate = !scene.blocks.is_empty();
        if simulate && backend == Backend::Gpu {
            bail!(
                "--backend gpu: the GPU granular backend is not available yet; use --backend cpu"
            );
        }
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
        let framing = frame_terrain(&hf);
        Ok(Self {
            backend: if simulate { "cpu" } else { "none" },
            lab,
            scene,
            hf,
            frame: 0,
            framing,
            fault: None,
        })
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
        let Some(lab) = &mut self.lab else {
            return StepOutcome::default();
        };
        if self.fault.is_some() {
            return StepOutcome::default();
        }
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

    /// The fault that stopped the simulation, if any.
    pub fn fault(&self) -> Option<&str> {
        self.fault.as_deref()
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
