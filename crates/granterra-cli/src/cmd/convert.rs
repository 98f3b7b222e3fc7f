//! `granterra convert`: the terrain manager's three conversions as stand-alone verbs.
//!
//! - `heightmap-to-particles HEIGHTMAP --out FILE.ply|.npy`: a square region of a heightmap
//!   (png/tiff/npy) becomes granules ([`granterra_core::convert::to_granules`]), optionally
//!   settled with the CPU stepper (`--settle-frames`), written as particles.
//! - `particles-to-heightmap PARTICLES --heightmap HEIGHTMAP --out FILE.npy|.png|.tif`: the
//!   particles are depth-rendered top-down (CPU rasteriser or the GPU pass) and spliced into
//!   the heightmap they came from.
//! - `mesh-to-particles MESH --particle-scale S --out FILE.ply|.npy`: the mesh's particle
//!   shell, with a summary of the rigid body (particles, mass, inertia).
//!
//! Inputs are never written over: `--out` may not name an input, and an existing output is
//! refused unless `--force` is given. Checks run before any work.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use granterra_core::convert::{
    ParticleSet, PatchSpec, Smoothing, ToGranulesOptions, ToHeightfieldOptions, camera_for_patch,
    depth_render, read_particles, splice_depth, to_granules, write_particles,
};
use granterra_core::granular::Material;
use granterra_core::heightfield::{self, Heightfield, LoadOptions};
use granterra_core::mesh::{ShellOptions, TriMesh, build_shell, particle_scale_for_density};

/// `granterra convert <what>`.
#[derive(Debug, clap::Args)]
pub struct ConvertArgs {
    #[command(subcommand)]
    pub what: ConvertWhat,
}

/// The conversions.
#[derive(Debug, clap::Subcommand)]
pub enum ConvertWhat {
    /// A square region of a heightmap (png/tiff/npy) to granules, written as particles
    /// (.ply: positions, body id, frozen flag; .npy: N x 3 or N x 4 float32).
    HeightmapToParticles(HeightmapToParticlesArgs),
    /// Particles (.ply/.npy) back into the heightmap they came from (depth render, splice),
    /// written as .npy, 16-bit .png or float .tif.
    ParticlesToHeightmap(ParticlesToHeightmapArgs),
    /// A mesh (obj/gltf/glb) to its particle shell, written as particles, with the rigid
    /// body's particle count, mass and inertia printed.
    MeshToParticles(MeshToParticlesArgs),
}

/// How the heightmap file becomes metres, and the patch (shared by both heightmap verbs).
#[derive(Debug, Clone, clap::Args)]
pub struct PatchArgs {
    /// Distance between heightmap samples, metres.
    #[arg(long, default_value_t = 1.0, value_name = "M")]
    pub cell_size: f32,
    /// Heights, metres, that an integer image's 0..max maps onto (and a 16-bit .png output's
    /// range).
    #[arg(long, value_name = "LO,HI", value_parser = parse_pair, default_value = "0,60")]
    pub height_range: [f32; 2],
    /// The patch, x0,z0,x1,z1 metres (a square); default: the largest square centred in the
    /// heightmap (or the patch recorded in a .ply input).
    #[arg(long, value_name = "X0,Z0,X1,Z1", value_parser = parse_region)]
    pub region: Option<[f32; 4]>,
    /// Particle diameter, metres (default 0.25, or the one recorded in a .ply input).
    #[arg(long, value_name = "S")]
    pub particle_scale: Option<f32>,
    /// Patch depth: the bedrock lies this far below the heightmap, metres (default 2.0, or
    /// the one recorded in a .ply input).
    #[arg(long, value_name = "M")]
    pub depth: Option<f32>,
}

/// `granterra convert heightmap-to-particles`.
#[derive(Debug, clap::Args)]
pub struct HeightmapToParticlesArgs {
    /// The heightmap: .png (8/16-bit), .tif/.tiff or .npy.
    pub heightmap: PathBuf,
    /// Output particles: .ply or .npy.
    #[arg(long, value_name = "FILE")]
    pub out: PathBuf,
    #[command(flatten)]
    pub patch: PatchArgs,
    /// Seed of the column jitter and the top granules' orientations.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// 20 ms frames to settle the granules with the CPU stepper (sand) before writing; 0
    /// writes them as placed.
    #[arg(long, default_value_t = 0, value_name = "N")]
    pub settle_frames: u32,
    /// Columns of a .npy output: 3 (x, y, z) or 4 (x, y, z, frozen).
    #[arg(long, default_value_t = 4, value_name = "C")]
    pub npy_columns: usize,
    /// Overwrite an existing output file.
    #[arg(long)]
    pub force: bool,
}

/// Depth render used by `particles-to-heightmap`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum DepthBackend {
    /// The CPU sphere rasteriser (the GPU pass's reference).
    Cpu,
    /// The GPU depth pass (granterra_gpu::depth).
    Gpu,
}

/// What `particles-to-heightmap`'s 3x3 Gaussians smooth.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum SmoothingArg {
    /// The change from the input heightmap (keeps its relief under the patch).
    Change,
    /// The spliced heights, as the paper does.
    Heights,
}

/// `granterra convert particles-to-heightmap`.
#[derive(Debug, clap::Args)]
pub struct ParticlesToHeightmapArgs {
    /// The particles: .ply or .npy (world metres).
    pub particles: PathBuf,
    /// The heightmap the particles came from (.png/.tif/.tiff/.npy).
    #[arg(long, value_name = "FILE")]
    pub heightmap: PathBuf,
    /// Output heightmap: .npy (float32 metres), .png (16-bit over --height-range) or
    /// .tif/.tiff (float32 metres).
    #[arg(long, value_name = "FILE")]
    pub out: PathBuf,
    #[command(flatten)]
    pub patch: PatchArgs,
    /// Side of the square depth image, pixels.
    #[arg(long, default_value_t = 1024, value_name = "PX")]
    pub resolution: u32,
    /// Depth render: the CPU rasteriser or the GPU pass.
    #[arg(long, value_enum, default_value_t = DepthBackend::Cpu)]
    pub backend: DepthBackend,
    /// What the two 3x3 Gaussians smooth: the change the particles made to the heightmap, or
    /// the spliced heights (the paper's).
    #[arg(long, value_enum, default_value_t = SmoothingArg::Change)]
    pub smoothing: SmoothingArg,
    /// Overwrite an existing output file.
    #[arg(long)]
    pub force: bool,
}

/// `granterra convert mesh-to-particles`.
#[derive(Debug, clap::Args)]
#[command(group(clap::ArgGroup::new("scale").required(true).args(["particle_scale", "figure1_density"])))]
pub struct MeshToParticlesArgs {
    /// The mesh: .obj, .gltf or .glb (metres).
    pub mesh: PathBuf,
    /// Particle diameter = sample spacing, metres.
    #[arg(long, value_name = "S")]
    pub particle_scale: Option<f32>,
    /// Instead of --particle-scale: the paper's Figure 1 "density" (0.25, 0.5), a particle
    /// diameter of density x (longest side) / 10.
    #[arg(long, value_name = "D")]
    pub figure1_density: Option<f32>,
    /// Density of the solid, kg/m^3 (mass and inertia come from the mesh's volume).
    #[arg(long, default_value_t = 700.0, value_name = "KG_M3")]
    pub density: f32,
    /// Output particles: .ply or .npy.
    #[arg(long, value_name = "FILE")]
    pub out: PathBuf,
    /// Columns of a .npy output: 3 (x, y, z) or 4 (x, y, z, frozen = 0).
    #[arg(long, default_value_t = 3, value_name = "C")]
    pub npy_columns: usize,
    /// Print the summary as JSON.
    #[arg(long)]
    pub json: bool,
    /// Overwrite an existing output file.
    #[arg(long)]
    pub force: bool,
}

/// Entry point of `granterra convert`.
pub fn main(args: ConvertArgs) -> Result<()> {
    match args.what {
        ConvertWhat::HeightmapToParticles(a) => heightmap_to_particles(a),
        ConvertWhat::ParticlesToHeightmap(a) => particles_to_heightmap(a),
        ConvertWhat::MeshToParticles(a) => mesh_to_particles(a),
    }
}

fn parse_floats<const N: usize>(s: &str) -> Result<[f32; N], String> {
    let parts: Vec<&str> = s.split(',').map(str::trim).collect();
    if parts.len() != N {
        return Err(format!("expected {N} comma-separated numbers, got `{s}`"));
    }
    let mut out = [0.0f32; N];
    for (o, p) in out.iter_mut().zip(&parts) {
        *o = p
            .parse::<f32>()
            .ok()
            .filter(|v| v.is_finite())
            .ok_or_else(|| format!("`{p}` is not a finite number"))?;
    }
    Ok(out)
}

fn parse_pair(s: &str) -> Result<[f32; 2], String> {
    parse_floats::<2>(s)
}

fn parse_region(s: &str) -> Result<[f32; 4], String> {
    parse_floats::<4>(s)
}

fn ext(path: &Path) -> String {
    path.extension()
        .and_then(|e| e.to_str())
        .map(str::to_ascii_lowercase)
        .unwrap_or_default()
}

/// Refuses an output that names an input, an existing output without `force`, and an
/// extension outside `allowed`.
fn check_output(out: &Path, inputs: &[&Path], allowed: &[&str], force: bool) -> Result<()> {
    // First: an output naming an input is refused whatever else is wrong with it.
    if out.exists() {
        let out_c = std::fs::canonicalize(out).ok();
        for i in inputs {
            let same = match (&out_c, std::fs::canonicalize(i).ok()) {
                (Some(a), Some(b)) => *a == b,
                _ => out == *i,
            };
            if same {
                bail!(
                    "{}: --out names an input file; refusing to write over it",
                    out.display()
                );
            }
        }
    }
    let e = ext(out);
    if !allowed.contains(&e.as_str()) {
        bail!(
            "{}: --out must end in {}",
            out.display(),
            allowed
                .iter()
                .map(|a| format!(".{a}"))
                .collect::<Vec<_>>()
                .join(", ")
        );
    }
    if out.is_dir() {
        bail!("{}: --out is a directory", out.display());
    }
    if out.exists() && !force {
        bail!(
            "{}: already exists; pass --force to overwrite it",
            out.display()
        );
    }
    Ok(())
}

fn positive(flag: &str, v: f32) -> Result<f32> {
    if v.is_finite() && v > 0.0 {
        Ok(v)
    } else {
        bail!("{flag}: {v} must be a positive finite number")
    }
}

fn load_heightmap(path: &Path, p: &PatchArgs) -> Result<Heightfield> {
    positive("--cell-size", p.cell_size)?;
    let opts = LoadOptions {
        cell_size_m: p.cell_size,
        height_range_m: p.height_range,
        scale_float_heights: false,
    };
    Ok(heightfield::load(path, &opts)?)
}

/// The patch from `--region`, `--particle-scale` and `--depth`, falling back to `recorded`
/// (a .ply input's comment) and then to the defaults.
fn patch_spec(hf: &Heightfield, p: &PatchArgs, recorded: Option<PatchSpec>) -> Result<PatchSpec> {
    let particle_scale = positive(
        "--particle-scale",
        p.particle_scale
            .or(recorded.map(|r| r.particle_scale_m))
            .unwrap_or(0.25),
    )?;
    let depth = positive(
        "--depth",
        p.depth.or(recorded.map(|r| r.depth_m)).unwrap_or(2.0),
    )?;
    let (center_m, size_m) = match (p.region, recorded) {
        (Some([x0, z0, x1, z1]), _) => {
            let (w, d) = (x1 - x0, z1 - z0);
            if !(w > 0.0 && d > 0.0) {
                bail!("--region: {x0},{z0},{x1},{z1} needs x0 < x1 and z0 < z1");
            }
            if (w - d).abs() > 1e-3 * w.max(d) {
                bail!("--region: {w} x {d} m is not square (patches are square)");
            }
            ([0.5 * (x0 + x1), 0.5 * (z0 + z1)], 0.5 * (w + d))
        }
        (None, Some(r)) => (r.center_m, r.size_m),
        (None, None) => {
            let o = hf.origin();
            let e = hf.extent();
            ([o[0] + 0.5 * e[0], o[1] + 0.5 * e[1]], e[0].min(e[1]))
        }
    };
    Ok(PatchSpec {
        center_m,
        size_m,
        particle_scale_m: particle_scale,
        depth_m: depth,
    })
}

fn heightmap_to_particles(a: HeightmapToParticlesArgs) -> Result<()> {
    check_output(&a.out, &[a.heightmap.as_path()], &["ply", "npy"], a.force)?;
    if a.npy_columns != 3 && a.npy_columns != 4 {
        bail!("--npy-columns: {} (3 or 4)", a.npy_columns);
    }
    let hf = load_heightmap(&a.heightmap, &a.patch)?;
    let spec = patch_spec(&hf, &a.patch, None)?;
    let opts = ToGranulesOptions {
        seed: a.seed,
        ..Default::default()
    };
    let patch =
        to_granules(&hf, &spec, &opts).with_context(|| format!("{}", a.heightmap.display()))?;
    let (set, settled) = if a.settle_frames > 0 {
        let mut sim = patch.build_sim(Material::default())?;
        let mut at_rest = false;
        let mut frames = 0;
        while frames < a.settle_frames && !at_rest {
            at_rest = sim.step_frame()?.at_rest;
            frames += 1;
        }
        (ParticleSet::from_sim(&patch, &sim), Some((frames, at_rest)))
    } else {
        (ParticleSet::from_patch(&patch), None)
    };
    write_particles(&a.out, &set, a.npy_columns)?;
    let lo = spec.min_m();
    let hi = spec.max_m();
    println!(
        "patch x {}..{} m, z {}..{} m, particle scale {} m, depth {} m",
        lo[0], hi[0], lo[1], hi[1], spec.particle_scale_m, spec.depth_m
    );
    println!(
        "granules {} ({} live, {} frozen), particles {}, {} chunks ({} bytes)",
        patch.granules(),
        patch.live,
        patch.frozen,
        set.len(),
        patch.chunks.len(),
        patch.total_bytes()
    );
    if let Some((frames, at_rest)) = settled {
        println!(
            "settled {frames} frames on the CPU stepper{}",
            if at_rest { " (at rest)" } else { "" }
        );
    }
    println!("wrote {}", a.out.display());
    Ok(())
}

fn particles_to_heightmap(a: ParticlesToHeightmapArgs) -> Result<()> {
    check_output(
        &a.out,
        &[a.particles.as_path(), a.heightmap.as_path()],
        &["npy", "png", "tif", "tiff"],
        a.force,
    )?;
    if a.resolution == 0 {
        bail!("--resolution: must be at least 1 pixel");
    }
    let set = read_particles(&a.particles)?;
    if set.is_empty() {
        bail!("{}: holds no particles", a.particles.display());
    }
    let mut hf = load_heightmap(&a.heightmap, &a.patch)?;
    let mut patch_args = a.patch.clone();
    if patch_args.particle_scale.is_none() {
        patch_args.particle_scale = set.diameter_m;
    }
    let spec = patch_spec(&hf, &patch_args, set.patch)?;
    let radius = 0.5 * spec.particle_scale_m;
    let positions = set.positions_vec3();
    let opts = ToHeightfieldOptions {
        resolution: [a.resolution, a.resolution],
        smoothing: match a.smoothing {
            SmoothingArg::Change => Smoothing::Change,
            SmoothingArg::Heights => Smoothing::Heights,
        },
        ..Default::default()
    };
    let hf_name = a.heightmap.display().to_string();
    let in_hf = |e: granterra_core::convert::ConvertError| anyhow::anyhow!("{hf_name}: {e}");
    let camera = camera_for_patch(&hf, &spec, &positions, radius).map_err(in_hf)?;
    let (image, adapter) = match a.backend {
        DepthBackend::Cpu => (
            depth_render(&positions, radius, &camera, a.resolution, a.resolution)
                .with_context(|| format!("{}", a.particles.display()))?,
            None,
        ),
        DepthBackend::Gpu => {
            let ctx = granterra_gpu::GpuContext::new(&granterra_gpu::ContextOptions::default())?;
            let renderer = granterra_gpu::depth::GpuDepthRenderer::new(&ctx);
            let image = renderer
                .render(
                    &ctx,
                    &positions,
                    radius,
                    &camera,
                    a.resolution,
                    a.resolution,
                )?
                .wait(&ctx)?;
            (image, Some(ctx.adapter_name().to_owned()))
        }
    };
    let report = splice_depth(&mut hf, &spec, &image, &opts).map_err(in_hf)?;
    match ext(&a.out).as_str() {
        "npy" => heightfield::save_npy(&hf, &a.out)?,
        "png" => heightfield::save_png16(&hf, &a.out, a.patch.height_range)?,
        _ => heightfield::save_tiff_f32(&hf, &a.out)?,
    }
    println!(
        "{} particles, depth render {} x {} on {}, {:.1}% of pixels covered",
        set.len(),
        a.resolution,
        a.resolution,
        adapter.as_deref().unwrap_or("the CPU"),
        100.0 * report.covered_fraction
    );
    println!(
        "samples x {}..{}, z {}..{} replaced; volume over the blended band {:.3} -> {:.3} m^3",
        report.rect.x0,
        report.rect.x1(),
        report.rect.z0,
        report.rect.z1(),
        report.volume_before_m3,
        report.volume_after_m3
    );
    println!("wrote {}", a.out.display());
    Ok(())
}

/// The printed summary of `mesh-to-particles`.
#[derive(Debug, serde::Serialize)]
struct ShellSummary {
    mesh: String,
    particle_scale_m: f32,
    particles: usize,
    boundary_particles: usize,
    gap_fill_particles: usize,
    density_kg_m3: f32,
    volume_m3: f32,
    mass_kg: f32,
    center_of_mass_m: [f32; 3],
    inertia_kg_m2: [[f32; 3]; 3],
    mass_source: String,
}

fn mesh_to_particles(a: MeshToParticlesArgs) -> Result<()> {
    check_output(&a.out, &[a.mesh.as_path()], &["ply", "npy"], a.force)?;
    if a.npy_columns != 3 && a.npy_columns != 4 {
        bail!("--npy-columns: {} (3 or 4)", a.npy_columns);
    }
    positive("--density", a.density)?;
    let mesh = TriMesh::load(&a.mesh)?;
    let s = match (a.particle_scale, a.figure1_density) {
        (Some(s), _) => positive("--particle-scale", s)?,
        (None, Some(d)) => {
            positive("--figure1-density", d)?;
            particle_scale_for_density(&mesh, d)
        }
        (None, None) => bail!("--particle-scale or --figure1-density is required"),
    };
    let extent = mesh.max_extent();
    if extent / s > 2048.0 {
        bail!(
            "{}: {extent} m long at a particle scale of {s} m is more than 2048 particles \
             along a side; use a larger --particle-scale",
            a.mesh.display()
        );
    }
    let shell = build_shell(&mesh, &ShellOptions::new(s, a.density))
        .with_context(|| format!("{}", a.mesh.display()))?;
    if shell.is_empty() {
        bail!(
            "{}: the shell at a particle scale of {s} m holds no particle",
            a.mesh.display()
        );
    }
    let set = ParticleSet::from_shell(&shell);
    write_particles(&a.out, &set, a.npy_columns)?;
    let summary = ShellSummary {
        mesh: a.mesh.display().to_string(),
        particle_scale_m: s,
        particles: shell.len(),
        boundary_particles: shell.boundary_particles,
        gap_fill_particles: shell.gap_fill_particles,
        density_kg_m3: shell.density_kg_m3,
        volume_m3: shell.volume_m3,
        mass_kg: shell.mass_kg,
        center_of_mass_m: shell.center_of_mass_m,
        inertia_kg_m2: shell.inertia_kg_m2,
        mass_source: format!("{:?}", shell.mass_source),
    };
    if a.json {
        println!("{}", serde_json::to_string_pretty(&summary)?);
    } else {
        println!(
            "{}: {} particles ({} boundary, {} gap fill) at {} m",
            summary.mesh,
            summary.particles,
            summary.boundary_particles,
            summary.gap_fill_particles,
            s
        );
        println!(
            "volume {:.6} m^3, mass {:.4} kg at {} kg/m^3 ({})",
            summary.volume_m3, summary.mass_kg, summary.density_kg_m3, summary.mass_source
        );
        let c = summary.center_of_mass_m;
        println!("centre of mass [{:.4}, {:.4}, {:.4}] m", c[0], c[1], c[2]);
        for (k, r) in summary.inertia_kg_m2.iter().enumerate() {
            println!(
                "{} [{:.6e}, {:.6e}, {:.6e}]",
                if k == 0 {
                    "inertia kg m^2"
                } else {
                    "              "
                },
                r[0],
                r[1],
                r[2]
            );
        }
        println!("wrote {}", a.out.display());
    }
    Ok(())
}
