//! The `convert` benchmark's set-ups and its CPU part (`granterra bench convert`; the
//! criterion benches in `benches/convert.rs` use the same set-up).
//!
//! - heightfield -> granules: [`bench_terrain`], a 51.5 m patch of 0.25 m particles, 2 m deep,
//!   over a rolling 64 m terrain of 1 m cells: about 100k granules;
//! - granules -> heightfield at 1024 x 1024 on the CPU: the depth render of the patch's
//!   granules as placed ([`placed_positions`]; the timing does not depend on settling) and the
//!   splice;
//! - mesh -> shell for a mesh at the paper's Figure 1 particle densities.
//!
//! Every timing is the median of `runs` runs (after one untimed warm-up run).

use std::time::Instant;

use glam::{Quat, Vec3};

use super::patch::PatchSpec;
use super::to_granules::{GranulePatch, ToGranulesOptions, to_granules};
use super::to_heightfield::{ToHeightfieldOptions, camera_for_patch, splice_depth};
use super::{ConvertError, depth_render};
use crate::granular::state::granule_offsets;
use crate::heightfield::Heightfield;
use crate::mesh::{MeshError, ShellOptions, TriMesh, build_shell, particle_scale_for_density};

/// A 64 m terrain of 1 m cells (two crossed sines) and a 51.5 m patch of 0.25 m particles,
/// 2 m deep: about 100k granules.
pub fn bench_terrain() -> (Heightfield, PatchSpec) {
    let n = 65;
    let mut data = Vec::with_capacity(n * n);
    for z in 0..n {
        for x in 0..n {
            let (x, z) = (x as f32, z as f32);
            data.push(
                10.0 + 1.5 * (x / 9.0).sin() * (z / 11.0).cos() + 0.5 * ((x + z) / 5.0).sin(),
            );
        }
    }
    let hf = Heightfield::from_vec(n, n, 1.0, data).expect("a valid 65 x 65 heightfield");
    let spec = PatchSpec {
        center_m: [32.0, 32.0],
        size_m: 51.5,
        particle_scale_m: 0.25,
        depth_m: 2.0,
    };
    (hf, spec)
}

/// World positions (metres) of every particle of a converted patch, as placed.
pub fn placed_positions(patch: &GranulePatch) -> Vec<Vec3> {
    patch
        .records()
        .flat_map(|r| {
            let q = Quat::from_array(r.orientation);
            let p = Vec3::from(r.position);
            granule_offsets().map(|o| patch.frame.to_world(p + q * o))
        })
        .collect()
}

/// Median, fastest and slowest of a set of timings, seconds.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct Timing {
    /// Median, seconds.
    pub median_s: f64,
    /// Fastest, seconds.
    pub min_s: f64,
    /// Slowest, seconds.
    pub max_s: f64,
    /// Runs timed.
    pub runs: usize,
}

impl Timing {
    /// The statistics of `samples` (seconds; not empty).
    pub fn of(mut samples: Vec<f64>) -> Self {
        samples.sort_by(f64::total_cmp);
        let n = samples.len();
        let median_s = if n == 0 {
            f64::NAN
        } else if n % 2 == 1 {
            samples[n / 2]
        } else {
            0.5 * (samples[n / 2 - 1] + samples[n / 2])
        };
        Self {
            median_s,
            min_s: samples.first().copied().unwrap_or(f64::NAN),
            max_s: samples.last().copied().unwrap_or(f64::NAN),
            runs: n,
        }
    }
}

/// Times `f` `runs` times after one untimed warm-up; returns the timing and the last result.
pub fn time_runs<T, E>(runs: usize, mut f: impl FnMut() -> Result<T, E>) -> Result<(Timing, T), E> {
    let mut last = f()?;
    let mut samples = Vec::with_capacity(runs);
    for _ in 0..runs.max(1) {
        let t = Instant::now();
        last = f()?;
        samples.push(t.elapsed().as_secs_f64());
    }
    Ok((Timing::of(samples), last))
}

/// Heightfield -> granules.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct ToGranulesBench {
    /// Granules (live and frozen).
    pub granules: usize,
    /// Live granules.
    pub live: usize,
    /// Particles.
    pub particles: usize,
    /// Chunks of the staged upload.
    pub chunks: usize,
    /// The conversion, chunks included.
    pub timing: Timing,
}

/// Granules -> heightfield on the CPU.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct ToHeightfieldBench {
    /// Depth image side, pixels.
    pub resolution: u32,
    /// Particles rendered.
    pub particles: usize,
    /// The depth render alone.
    pub render: Timing,
    /// Depth to height, sampling, Gaussian, splice and border blend.
    pub splice: Timing,
    /// Render and splice together.
    pub total: Timing,
}

/// Mesh -> particle shell at one density.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct ShellBench {
    /// The paper's Figure 1 particle density.
    pub density: f32,
    /// Particle diameter it gives, metres (model units).
    pub particle_scale_m: f32,
    /// Particles of the shell.
    pub particles: usize,
    /// Of which placed by the paper's rule.
    pub boundary_particles: usize,
    /// Building the shell (signed distance field, particles, mass properties).
    pub timing: Timing,
}

/// The CPU part of the `convert` benchmark.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct ConvertBenchReport {
    /// Runs per measurement.
    pub runs: usize,
    /// Worker threads of the rayon pool.
    pub threads: usize,
    /// Heightfield -> granules.
    pub to_granules: ToGranulesBench,
    /// Granules -> heightfield on the CPU.
    pub to_heightfield_cpu: ToHeightfieldBench,
    /// The mesh timed.
    pub mesh: String,
    /// Mesh -> shell at each density.
    pub shells: Vec<ShellBench>,
}

/// Errors of the benchmark.
#[derive(Debug, thiserror::Error)]
pub enum ConvertBenchError {
    /// A conversion failed.
    #[error(transparent)]
    Convert(#[from] ConvertError),
    /// The mesh failed to load or convert.
    #[error(transparent)]
    Mesh(#[from] MeshError),
}

/// Runs the CPU part: `runs` timed runs of each measurement at a `resolution`^2 depth image,
/// shells of `mesh` (named `mesh_name`) at each of `densities`.
pub fn run_cpu(
    runs: usize,
    resolution: u32,
    mesh: &TriMesh,
    mesh_name: &str,
    densities: &[f32],
) -> Result<ConvertBenchReport, ConvertBenchError> {
    let (hf, spec) = bench_terrain();
    let opts = ToGranulesOptions::default();
    let (t_gran, patch) = time_runs(runs, || to_granules(&hf, &spec, &opts))?;
    let positions = placed_positions(&patch);
    let r = 0.5 * spec.particle_scale_m;
    let cam = camera_for_patch(&hf, &spec, &positions, r)?;
    let (t_render, img) = time_runs(runs, || {
        depth_render(&positions, r, &cam, resolution, resolution)
    })?;
    let h_opts = ToHeightfieldOptions {
        resolution: [resolution, resolution],
        ..Default::default()
    };
    let (t_splice, _) = time_runs(runs, || {
        let mut h = hf.clone();
        splice_depth(&mut h, &spec, &img, &h_opts)
    })?;
    let (t_total, _) = time_runs(runs, || {
        let mut h = hf.clone();
        let img = depth_render(&positions, r, &cam, resolution, resolution)?;
        splice_depth(&mut h, &spec, &img, &h_opts)
    })?;
    let mut shells = Vec::new();
    for &d in densities {
        let s = particle_scale_for_density(mesh, d);
        let (t, shell) = time_runs(runs, || build_shell(mesh, &ShellOptions::new(s, 700.0)))?;
        shells.push(ShellBench {
            density: d,
            particle_scale_m: s,
            particles: shell.len(),
            boundary_particles: shell.boundary_particles,
            timing: t,
        });
    }
    Ok(ConvertBenchReport {
        runs: runs.max(1),
        threads: rayon::current_num_threads(),
        to_granules: ToGranulesBench {
            granules: patch.granules(),
            live: patch.live,
            particles: patch.particles(),
            chunks: patch.chunks.len(),
            timing: t_gran,
        },
        to_heightfield_cpu: ToHeightfieldBench {
            resolution,
            particles: positions.len(),
            render: t_render,
            splice: t_splice,
            total: t_total,
        },
        mesh: mesh_name.to_owned(),
        shells,
    })
}
