//! The `dem` benchmark: a settled bed of granules in a walled box, timed over K substeps.

use std::time::Instant;

use serde::Serialize;

use super::lab::{BlockSpec, Ground, LabSim};
use super::material::{GranularModel, MaterialSpec};
use super::{FRAME_DT, GranularError};

/// Options of [`dem_bench`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DemBenchOptions {
    /// Granules in the bed (about; the lattice fill rounds).
    pub granules: usize,
    /// Substeps timed.
    pub steps: usize,
    /// Rayon threads (0: rayon's default).
    pub threads: usize,
    /// The model that steps the bed.
    pub model: GranularModel,
}

impl DemBenchOptions {
    /// Refuses zero granules or zero steps, naming the field.
    pub fn validate(&self) -> Result<(), GranularError> {
        if self.granules == 0 || self.steps == 0 {
            return Err(GranularError::InvalidParameter {
                field: if self.granules == 0 {
                    "granules"
                } else {
                    "steps"
                }
                .into(),
                value: 0.0,
                reason: "must be positive",
            });
        }
        Ok(())
    }
}

impl Default for DemBenchOptions {
    fn default() -> Self {
        Self {
            granules: 5_832,
            steps: 2_000,
            threads: 0,
            model: GranularModel::Dem,
        }
    }
}

/// What [`dem_bench`] measured.
#[derive(Debug, Clone, Serialize)]
pub struct DemBenchReport {
    /// The model that stepped the bed.
    pub model: GranularModel,
    /// Granules in the bed.
    pub granules: usize,
    /// Particles in the bed.
    pub particles: usize,
    /// Threads used.
    pub threads: usize,
    /// Frames spent settling (not timed).
    pub settle_frames: u32,
    /// Substeps timed.
    pub steps: usize,
    /// Wall seconds of the timed substeps.
    pub wall_s: f64,
    /// Particles x substeps / wall seconds.
    pub particle_steps_per_s: f64,
    /// Substeps per 20 ms frame.
    pub substeps_per_frame: u32,
    /// Contact passes per 20 ms frame (substeps times the passes of one).
    pub passes_per_frame: u32,
    /// Simulated seconds per wall second with 20 ms frames.
    pub real_time_factor: f64,
    /// Bytes of all simulation buffers.
    pub buffer_bytes: usize,
    /// Buffer bytes per particle.
    pub bytes_per_particle: f64,
    /// Peak resident set of the process (VmHWM), bytes, if known.
    pub peak_rss_bytes: Option<u64>,
    /// Contacts in the last substep (pairs counted from both sides).
    pub contacts: u64,
    /// CPU seconds used during the timed substeps (all threads; compare with `wall_s` x
    /// `threads` to see whether the machine was shared).
    pub cpu_s: Option<f64>,
    /// Neighbour-list builds during the timed substeps (CPU stepper; `None` for the GPU
    /// backend, which searches its grid every substep).
    pub neighbour_builds: Option<u64>,
}

/// CPU seconds (user + system, all threads) this process has used, from /proc/self/stat.
pub fn process_cpu_s() -> Option<f64> {
    let s = std::fs::read_to_string("/proc/self/stat").ok()?;
    let rest = &s[s.rfind(')')? + 2..];
    let f: Vec<&str> = rest.split_whitespace().collect();
    let ut: f64 = f.get(11)?.parse().ok()?;
    let st: f64 = f.get(12)?.parse().ok()?;
    Some((ut + st) / 100.0)
}

/// Peak resident set size of this process (VmHWM of /proc/self/status), bytes.
pub fn peak_rss_bytes() -> Option<u64> {
    let s = std::fs::read_to_string("/proc/self/status").ok()?;
    let line = s.lines().find(|l| l.starts_with("VmHWM:"))?;
    let kb: u64 = line.split_whitespace().nth(1)?.parse().ok()?;
    Some(kb * 1024)
}

/// Builds a bed of about `granules` sand granules in a walled square box (particle scale
/// 5 cm) stepped by `model`, settles it for 1.5 simulated seconds (not timed), then times
/// `steps` substeps (at the substep of the last settling frame).
pub fn dem_bench(opts: &DemBenchOptions) -> Result<DemBenchReport, GranularError> {
    opts.validate()?;
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(opts.threads)
        .build()
        .map_err(|e| GranularError::Io {
            path: "rayon thread pool".into(),
            message: e.to_string(),
        })?;
    pool.install(|| run(opts, pool.current_num_threads()))
}

/// The benchmark's bed: about `granules` sand granules in a walled square box at particle
/// scale 5 cm, about 3/2 as wide as the loose lattice is high, as a laboratory sim (not yet
/// stepped). The GPU benchmark uploads the same bed.
pub fn bench_bed(granules: usize) -> Result<LabSim, GranularError> {
    bench_bed_of(granules, GranularModel::Dem)
}

/// [`bench_bed`] stepped by `model`.
pub fn bench_bed_of(granules: usize, model: GranularModel) -> Result<LabSim, GranularError> {
    let s = 0.05f32;
    // Side n cells of 2 diameters.
    let side = ((granules as f32).powf(1.0 / 3.0) * 1.15).ceil().max(2.0);
    let layers = (granules as f32 / (side * side)).ceil().max(1.0);
    let w = side * 2.0 * s + 1.24 * s;
    let h = layers * 2.0 * s + 1.24 * s;
    let block = BlockSpec::Box {
        min: [0.0, 0.0, 0.0],
        max: [w, h, w],
        particle_scale_m: s,
        base_y_m: None,
    };
    let ground = Ground::flat(0.0, [0.0, 0.0], [w, w]).with_walls(true);
    let material = MaterialSpec {
        model: Some(model),
        ..MaterialSpec::default()
    };
    LabSim::new(&[block], &material, ground, 1)
}

fn run(opts: &DemBenchOptions, threads: usize) -> Result<DemBenchReport, GranularError> {
    let mut lab = bench_bed_of(opts.granules, opts.model)?;
    let settle_frames = 75;
    for _ in 0..settle_frames {
        lab.step_frame()?;
    }
    let sim = lab.sim_mut();
    let particles = sim.state().particles.len();
    let granules = sim.state().bodies.len();
    let cpu0 = process_cpu_s();
    let builds0 = sim.neighbours().builds();
    let t0 = Instant::now();
    let mut contacts = 0;
    for _ in 0..opts.steps {
        contacts = sim.substep()?.contacts;
    }
    let wall_s = t0.elapsed().as_secs_f64();
    let cpu_s = process_cpu_s().zip(cpu0).map(|(a, b)| a - b);
    let neighbour_builds = sim.neighbours().builds() - builds0;
    let sub = sim.substeps_per_frame();
    let sim_s = opts.steps as f64 * (FRAME_DT as f64 / sub as f64);
    let bytes = sim.bytes();
    Ok(DemBenchReport {
        model: opts.model,
        granules,
        particles,
        threads,
        settle_frames,
        steps: opts.steps,
        wall_s,
        particle_steps_per_s: particles as f64 * opts.steps as f64 / wall_s,
        substeps_per_frame: sub,
        passes_per_frame: sub * sim.passes_per_substep(),
        real_time_factor: sim_s / wall_s,
        buffer_bytes: bytes,
        bytes_per_particle: bytes as f64 / particles as f64,
        peak_rss_bytes: peak_rss_bytes(),
        contacts,
        cpu_s,
        neighbour_builds: Some(neighbour_builds),
    })
}
