//! The particle shell an object enters a patch as: the paper's "particle at every negative
//! sample of the signed distance field that lies next to a positive one", as one rigid body
//! whose mass properties come from the mesh's volume, not from the particles.
//!
//! The field is sampled at the particle spacing (spacing = particle diameter = the patch's
//! particle scale `s`), padded by [`ShellOptions::padding_cells`]. A sample becomes a shell
//! particle when it is solid (inside, or on the surface to within 1e-3 `s`, so that a face
//! lying on a sample plane does not flip with rounding) and one of its six face neighbours is
//! not, so the shell blocks every 6-connected path from outside to inside.
//!
//! The paper's rule alone leaves two kinds of gap. Parts thinner than the spacing may hold no
//! inside sample and vanish (ears, rims, plates), and even on a thick flat face the boundary
//! layer can lie up to one spacing below the surface, so a point of the surface may be up to
//! 1.22 `s` from the nearest particle. With [`ShellOptions::close_gaps`] (the default) the
//! surface is sampled every 0.1 `s`, and wherever no shell particle lies within 0.9 `s` of a
//! surface point, the deepest grid sample within 0.9 `s` of it (the grid's nearest sample is
//! always within 0.87 `s`) is added, so every point of the mesh surface has a particle centre
//! within one spacing: a foreign particle cannot bring its centre to the surface without
//! overlapping the shell.
//! [`ParticleShell::boundary_particles`] and [`ParticleShell::gap_fill_particles`] count the two.
//!
//! **Particle density (the paper's Figure 1).** The paper converts a barrel and the Stanford
//! bunny at "densities" 0.25 and 0.5 and calls them "two different particle scales ...
//! corresponding to two differently scaled particle systems": the density is the particle
//! scale in the model's own units, and it does not give the models' sizes. The bunny's own
//! units (the npm package's) make it 9.9 units along its longest side, so we take a model as
//! 10 units along the longest side `L` of its bounding box: [`particle_scale_for_density`]
//! gives the particle diameter `s = density * L / 10`. Density 0.25 is the finer shell (about
//! 40 particles along the longest side), 0.5 the coarser. Our barrel at 0.25 has about 4,300
//! particles (3,400 by the paper's rule alone), the same order as the paper's barrel of 6,261
//! particles in its first test scene.

use super::mass::{MassSource, mass_properties};
use super::sdf::{SignStats, SignedDistanceField};
use super::{MeshError, TriMesh};
use glam::DVec3;
use rayon::prelude::*;
use std::collections::{HashMap, HashSet};
use std::sync::Arc;

/// How to build a particle shell. Plain options with documented defaults.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ShellOptions {
    /// Particle diameter = sample spacing = the patch's particle scale `s` (metres; default
    /// 0.25, the default patch particle scale).
    pub particle_diameter_m: f32,
    /// Density of the solid (kg/m³; default 700, a wooden barrel).
    pub density_kg_m3: f32,
    /// Samples of margin around the mesh's bounding box (default 2).
    pub padding_cells: usize,
    /// Add particles wherever a point of the surface is farther than one spacing from the
    /// paper's boundary particles, e.g. parts thinner than the spacing (default true).
    pub close_gaps: bool,
}

impl Default for ShellOptions {
    fn default() -> Self {
        Self {
            particle_diameter_m: 0.25,
            density_kg_m3: 700.0,
            padding_cells: 2,
            close_gaps: true,
        }
    }
}

impl ShellOptions {
    /// Default options at the given particle diameter (metres) and density (kg/m³).
    pub fn new(particle_diameter_m: f32, density_kg_m3: f32) -> Self {
        Self {
            particle_diameter_m,
            density_kg_m3,
            ..Self::default()
        }
    }
}

/// One rigid body made of the surface shell of particles of a mesh, in world metres in the
/// mesh's frame (the stepper divides by the particle scale).
#[derive(Clone, Debug, PartialEq)]
pub struct ParticleShell {
    /// Particle centres relative to the centre of mass (metres, mesh axes).
    pub offsets_m: Vec<[f32; 3]>,
    /// Particle diameter (metres), equal to the sample spacing.
    pub particle_diameter_m: f32,
    /// Density used for the mass properties (kg/m³).
    pub density_kg_m3: f32,
    /// Mass of the solid the mesh bounds (kg).
    pub mass_kg: f32,
    /// Inertia tensor about the centre of mass, mesh axes (kg m²).
    pub inertia_kg_m2: [[f32; 3]; 3],
    /// Centre of mass in the mesh frame (metres); offsets are relative to it.
    pub center_of_mass_m: [f32; 3],
    /// Volume of the solid (cubic metres).
    pub volume_m3: f32,
    /// Whether the mass properties are exact mesh integrals or a sample sum (open mesh).
    pub mass_source: MassSource,
    /// Particles placed by the paper's rule (inside samples with an outside face neighbour).
    pub boundary_particles: usize,
    /// Particles added by the gap-closing pass ([`ShellOptions::close_gaps`]).
    pub gap_fill_particles: usize,
    /// How the field's inside/outside was decided.
    pub sign_stats: SignStats,
}

impl ParticleShell {
    /// Number of particles.
    pub fn len(&self) -> usize {
        self.offsets_m.len()
    }

    /// True when the shell has no particles.
    pub fn is_empty(&self) -> bool {
        self.offsets_m.is_empty()
    }

    /// The same shell with its mass and inertia rescaled to another density.
    pub fn with_density(&self, density_kg_m3: f32) -> Result<Self, MeshError> {
        check_positive("density (kg/m^3)", density_kg_m3)?;
        let k = density_kg_m3 / self.density_kg_m3;
        let mut s = self.clone();
        s.density_kg_m3 = density_kg_m3;
        s.mass_kg *= k;
        s.inertia_kg_m2 = s.inertia_kg_m2.map(|r| r.map(|v| v * k));
        Ok(s)
    }
}

/// The particle diameter (metres) for the paper's Figure 1 "density": `density * L / 10`, with
/// `L` the longest side of the mesh's bounding box (see the module documentation).
pub fn particle_scale_for_density(mesh: &TriMesh, density: f32) -> f32 {
    density * mesh.max_extent() / 10.0
}

fn check_positive(name: &'static str, value: f32) -> Result<(), MeshError> {
    if value.is_finite() && value > 0.0 {
        Ok(())
    } else {
        Err(MeshError::InvalidParameter { name, value })
    }
}

/// Builds the particle shell of `mesh` (see the module documentation).
pub fn build_shell(mesh: &TriMesh, options: &ShellOptions) -> Result<ParticleShell, MeshError> {
    check_positive("particle diameter (m)", options.particle_diameter_m)?;
    check_positive("density (kg/m^3)", options.density_kg_m3)?;
    mesh.validate("mesh")?;
    let mass = mass_properties(mesh, options.density_kg_m3)?;
    let sdf = SignedDistanceField::build_narrow_band(
        mesh,
        options.particle_diameter_m,
        options.padding_cells.max(1),
    )?;
    let grid = sdf.grid;
    let [nx, ny, nz] = grid.dims;
    let surface_eps = 1e-3 * options.particle_diameter_m;
    let inside: Vec<bool> = sdf
        .inside
        .iter()
        .zip(&sdf.values)
        .map(|(&ins, &d)| ins || d.abs() <= surface_eps)
        .collect();
    let mut shell = vec![false; grid.len()];
    let mut boundary = 0usize;
    for k in 0..nz {
        for j in 0..ny {
            for i in 0..nx {
                let idx = grid.index(i, j, k);
                if !inside[idx] {
                    continue;
                }
                let outside_neighbour = i == 0
                    || j == 0
                    || k == 0
                    || i + 1 == nx
                    || j + 1 == ny
                    || k + 1 == nz
                    || !inside[idx - 1]
                    || !inside[idx + 1]
                    || !inside[idx - nx]
                    || !inside[idx + nx]
                    || !inside[idx - nx * ny]
                    || !inside[idx + nx * ny];
                if outside_neighbour {
                    shell[idx] = true;
                    boundary += 1;
                }
            }
        }
    }
    let mut gap_fill = 0usize;
    if options.close_gaps {
        let verts: Vec<DVec3> = mesh.positions.iter().map(|&p| grid.to_grid(p)).collect();
        let added: Vec<Vec<usize>> = mesh
            .triangles
            .par_iter()
            .map(|t| close_gaps(&verts, t, &grid.dims, &shell, &sdf.values))
            .collect();
        for idx in added.into_iter().flatten() {
            if !shell[idx] {
                shell[idx] = true;
                gap_fill += 1;
            }
        }
    }
    let com = mass.center_of_mass_m;
    let mut offsets_m = Vec::with_capacity(boundary + gap_fill);
    for (idx, _) in shell.iter().enumerate().filter(|(_, s)| **s) {
        let c = grid.coords(idx);
        let p = grid.position(c[0], c[1], c[2]);
        offsets_m.push([0, 1, 2].map(|a| (p[a] - com[a]) as f32));
    }
    Ok(ParticleShell {
        offsets_m,
        particle_diameter_m: options.particle_diameter_m,
        density_kg_m3: options.density_kg_m3,
        mass_kg: mass.mass_kg as f32,
        inertia_kg_m2: mass.inertia_kg_m2.map(|r| r.map(|v| v as f32)),
        center_of_mass_m: com.map(|v| v as f32),
        volume_m3: mass.volume_m3 as f32,
        mass_source: mass.source,
        boundary_particles: boundary,
        gap_fill_particles: gap_fill,
        sign_stats: sdf.sign_stats,
    })
}

/// Samples triangle `t` (grid units) at most 0.1 cells apart; returns the grid samples to add so that
/// each surface point has a shell sample within 0.9 cells, choosing the deepest candidate.
fn close_gaps(
    verts: &[DVec3],
    t: &[u32; 3],
    dims: &[usize; 3],
    shell: &[bool],
    sdf: &[f32],
) -> Vec<usize> {
    const STEP: f64 = 0.1;
    const REACH2: f64 = 0.9 * 0.9;
    let [p0, p1, p2] = t.map(|i| verts[i as usize]);
    // Rows parallel to the longest edge `ab`, at most STEP apart, each sampled at most STEP
    // apart: every point of the triangle is within STEP of a sample, and the number of
    // samples follows the area, not the square of the longest edge.
    let edges = [(p0, p1, p2), (p1, p2, p0), (p2, p0, p1)];
    let (a, b, c) = edges
        .into_iter()
        .max_by(|x, y| x.0.distance(x.1).total_cmp(&y.0.distance(y.1)))
        .unwrap_or((p0, p1, p2));
    let ab = b - a;
    let len = ab.length();
    let height = if len > 0.0 {
        ab.cross(c - a).length() / len
    } else {
        0.0
    };
    let rows = ((height / STEP).ceil() as usize).max(1);
    let mut added: Vec<usize> = Vec::new();
    let mut added_set: HashSet<usize> = HashSet::new();
    let index = |x: i64, y: i64, z: i64| -> Option<usize> {
        if x < 0 || y < 0 || z < 0 {
            return None;
        }
        let (x, y, z) = (x as usize, y as usize, z as usize);
        (x < dims[0] && y < dims[1] && z < dims[2]).then(|| x + dims[0] * (y + dims[1] * z))
    };
    let mut last_hit: Option<usize> = None;
    for r in 0..=rows {
        let tr = r as f64 / rows as f64;
        let (start, end) = (a + (c - a) * tr, b + (c - b) * tr);
        let cols = ((start.distance(end) / STEP).ceil() as usize).max(1);
        for k in 0..=cols {
            let q = start + (end - start) * (k as f64 / cols as f64);
            // The shell sample that served the previous point usually serves this one too.
            if let Some(h) = last_hit {
                let hc = [
                    h % dims[0],
                    (h / dims[0]) % dims[1],
                    h / (dims[0] * dims[1]),
                ];
                let hp = DVec3::new(hc[0] as f64, hc[1] as f64, hc[2] as f64);
                if hp.distance_squared(q) <= REACH2 {
                    continue;
                }
            }
            let base = q.floor();
            let mut found = None;
            let mut deepest: Option<(f32, usize)> = None;
            'search: for dz in -1..=2i64 {
                for dy in -1..=2i64 {
                    for dx in -1..=2i64 {
                        let (x, y, z) =
                            (base.x as i64 + dx, base.y as i64 + dy, base.z as i64 + dz);
                        let Some(idx) = index(x, y, z) else { continue };
                        let p = DVec3::new(x as f64, y as f64, z as f64);
                        if p.distance_squared(q) > REACH2 {
                            continue;
                        }
                        if shell[idx] || added_set.contains(&idx) {
                            found = Some(idx);
                            break 'search;
                        }
                        if deepest.is_none_or(|(d, _)| sdf[idx] < d) {
                            deepest = Some((sdf[idx], idx));
                        }
                    }
                }
            }
            if found.is_none()
                && let Some((_, idx)) = deepest
            {
                added.push(idx);
                added_set.insert(idx);
                found = Some(idx);
            }
            last_hit = found;
        }
    }
    added
}

/// Particle shells keyed by (mesh content hash, particle diameter, padding, gap closing): the
/// same mesh at the same scale is built once; another density is a cheap rescale of the cached
/// shell.
#[derive(Debug, Default)]
pub struct ShellCache {
    geometry: HashMap<GeometryKey, Arc<ParticleShell>>,
    by_density: HashMap<(GeometryKey, u32), Arc<ParticleShell>>,
    builds: usize,
}

type GeometryKey = (u64, u32, usize, bool);

impl ShellCache {
    /// An empty cache.
    pub fn new() -> Self {
        Self::default()
    }

    /// The shell of `mesh` with `options`, built on the first request for this mesh and scale.
    pub fn get_or_build(
        &mut self,
        mesh: &TriMesh,
        options: &ShellOptions,
    ) -> Result<Arc<ParticleShell>, MeshError> {
        check_positive("particle diameter (m)", options.particle_diameter_m)?;
        check_positive("density (kg/m^3)", options.density_kg_m3)?;
        let gkey = (
            mesh.content_hash(),
            options.particle_diameter_m.to_bits(),
            options.padding_cells,
            options.close_gaps,
        );
        let dkey = (gkey, options.density_kg_m3.to_bits());
        if let Some(s) = self.by_density.get(&dkey) {
            return Ok(Arc::clone(s));
        }
        let shell = match self.geometry.get(&gkey) {
            Some(base) => Arc::new(base.with_density(options.density_kg_m3)?),
            None => {
                let built = Arc::new(build_shell(mesh, options)?);
                self.builds += 1;
                self.geometry.insert(gkey, Arc::clone(&built));
                built
            }
        };
        self.by_density.insert(dkey, Arc::clone(&shell));
        Ok(shell)
    }

    /// How many shells were built (not rescaled or found).
    pub fn builds(&self) -> usize {
        self.builds
    }

    /// Number of distinct (mesh, scale) shells held.
    pub fn len(&self) -> usize {
        self.geometry.len()
    }

    /// True when nothing is cached.
    pub fn is_empty(&self) -> bool {
        self.geometry.is_empty()
    }

    /// Drops every cached shell.
    pub fn clear(&mut self) {
        self.geometry.clear();
        self.by_density.clear();
    }
}
