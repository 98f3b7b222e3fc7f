//! Mass, centre of mass and inertia tensor of the solid a mesh bounds, for a uniform density.
//!
//! A closed, consistently oriented mesh ([`TriMesh::is_closed`] after welding) is integrated
//! exactly with the divergence theorem: each triangle contributes the integrals of
//! `1, x, y, z, x², y², z², xy, yz, zx` over the tetrahedron it spans with a reference point
//! (Eberly, "Polyhedral Mass Properties (Revisited)", after Mirtich 1996), in `f64` about the
//! bounding-box centre. A mesh that is inside out as a whole is flipped. A mesh that is not
//! closed (holes, flipped faces) falls back to summing the inside samples of a grid classified
//! as in [`super::classify_inside`] (each a small cube with its own inertia); [`MassSource`]
//! says which was used.

use super::sdf::{SampleGrid, classify_inside};
use super::{MeshError, TriMesh};
use glam::DVec3;

/// Where a body's mass properties came from.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum MassSource {
    /// Exact divergence-theorem integrals over the closed mesh.
    ClosedMesh,
    /// The mesh is not closed: sum over the inside samples of a grid of this spacing (metres).
    InsideSamples {
        /// Spacing of the integration grid (metres).
        spacing_m: f32,
    },
}

/// Mass properties of a solid of uniform density.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct MassProperties {
    /// Enclosed volume (cubic metres).
    pub volume_m3: f64,
    /// Mass (kilograms): density times volume.
    pub mass_kg: f64,
    /// Centre of mass in the mesh frame (metres).
    pub center_of_mass_m: [f64; 3],
    /// Inertia tensor about the centre of mass, mesh axes (kg m²).
    pub inertia_kg_m2: [[f64; 3]; 3],
    /// How they were computed.
    pub source: MassSource,
}

/// Number of samples along the longest side of the fallback integration grid.
pub const FALLBACK_SAMPLES_PER_EXTENT: f64 = 96.0;

/// Mass properties of the mesh's solid at `density_kg_m3`. The fallback integration grid has
/// [`FALLBACK_SAMPLES_PER_EXTENT`] samples along the longest side.
pub fn mass_properties(mesh: &TriMesh, density_kg_m3: f32) -> Result<MassProperties, MeshError> {
    if !(density_kg_m3.is_finite() && density_kg_m3 > 0.0) {
        return Err(MeshError::InvalidParameter {
            name: "density (kg/m^3)",
            value: density_kg_m3,
        });
    }
    let rho = f64::from(density_kg_m3);
    let welded = mesh.welded();
    let extent = f64::from(mesh.max_extent());
    if welded.is_closed() {
        let props = closed_mesh_integrals(&welded, rho);
        // A closed mesh of (numerically) zero volume, e.g. a doubled sheet, is not a solid.
        if props.volume_m3 > 1e-9 * extent.powi(3) {
            return Ok(props);
        }
        return Err(MeshError::NoVolume);
    }
    let spacing = (extent / FALLBACK_SAMPLES_PER_EXTENT) as f32;
    let grid = SampleGrid::around(mesh, spacing, 1)?;
    let (inside, _) = classify_inside(mesh, &grid);
    samples_integrals(&grid, &inside, rho)
}

/// Divergence-theorem integrals; the mesh must be closed. Orientation is fixed up as a whole.
fn closed_mesh_integrals(mesh: &TriMesh, rho: f64) -> MassProperties {
    let (lo, hi) = mesh.bounds();
    let c0 = DVec3::from([0, 1, 2].map(|a| 0.5 * (f64::from(lo[a]) + f64::from(hi[a]))));
    let mut int = [0.0f64; 10];
    for t in &mesh.triangles {
        let [p0, p1, p2] = t.map(|i| DVec3::from(mesh.positions[i as usize].map(f64::from)) - c0);
        let d = (p1 - p0).cross(p2 - p0);
        let (f1x, f2x, f3x, g0x, g1x, g2x) = subexpressions(p0.x, p1.x, p2.x);
        let (_, f2y, f3y, g0y, g1y, g2y) = subexpressions(p0.y, p1.y, p2.y);
        let (_, f2z, f3z, g0z, g1z, g2z) = subexpressions(p0.z, p1.z, p2.z);
        int[0] += d.x * f1x;
        int[1] += d.x * f2x;
        int[2] += d.y * f2y;
        int[3] += d.z * f2z;
        int[4] += d.x * f3x;
        int[5] += d.y * f3y;
        int[6] += d.z * f3z;
        int[7] += d.x * (p0.y * g0x + p1.y * g1x + p2.y * g2x);
        int[8] += d.y * (p0.z * g0y + p1.z * g1y + p2.z * g2y);
        int[9] += d.z * (p0.x * g0z + p1.x * g1z + p2.x * g2z);
    }
    let mult = [
        1.0 / 6.0,
        1.0 / 24.0,
        1.0 / 24.0,
        1.0 / 24.0,
        1.0 / 60.0,
        1.0 / 60.0,
        1.0 / 60.0,
        1.0 / 120.0,
        1.0 / 120.0,
        1.0 / 120.0,
    ];
    for (v, m) in int.iter_mut().zip(mult) {
        *v *= m;
    }
    if int[0] < 0.0 {
        // Inside out as a whole.
        int.iter_mut().for_each(|v| *v = -*v);
    }
    let volume = int[0];
    let cm = DVec3::new(int[1], int[2], int[3]) / volume;
    // Second moments about the centre of mass (per unit density).
    let xx = int[4] - volume * cm.x * cm.x;
    let yy = int[5] - volume * cm.y * cm.y;
    let zz = int[6] - volume * cm.z * cm.z;
    let xy = int[7] - volume * cm.x * cm.y;
    let yz = int[8] - volume * cm.y * cm.z;
    let zx = int[9] - volume * cm.z * cm.x;
    let inertia = [
        [yy + zz, -xy, -zx],
        [-xy, xx + zz, -yz],
        [-zx, -yz, xx + yy],
    ]
    .map(|r| r.map(|v| v * rho));
    MassProperties {
        volume_m3: volume,
        mass_kg: volume * rho,
        center_of_mass_m: (cm + c0).to_array(),
        inertia_kg_m2: inertia,
        source: MassSource::ClosedMesh,
    }
}

/// Eberly's subexpressions of the polynomial integrals over a triangle.
fn subexpressions(w0: f64, w1: f64, w2: f64) -> (f64, f64, f64, f64, f64, f64) {
    let temp0 = w0 + w1;
    let f1 = temp0 + w2;
    let temp1 = w0 * w0;
    let temp2 = temp1 + w1 * temp0;
    let f2 = temp2 + w2 * f1;
    let f3 = w0 * temp1 + w1 * temp2 + w2 * f2;
    let g0 = f2 + w0 * (f1 + w0);
    let g1 = f2 + w1 * (f1 + w1);
    let g2 = f2 + w2 * (f1 + w2);
    (f1, f2, f3, g0, g1, g2)
}

/// Sums inside samples as cubes of side `grid.spacing`.
fn samples_integrals(
    grid: &SampleGrid,
    inside: &[bool],
    rho: f64,
) -> Result<MassProperties, MeshError> {
    let h = grid.spacing;
    let cell = h * h * h;
    let mut n = 0usize;
    let mut first = DVec3::ZERO;
    let mut second = [0.0f64; 6]; // xx yy zz xy yz zx
    // Accumulate about the grid's centre for accuracy.
    let centre = DVec3::from(grid.position(grid.dims[0] / 2, grid.dims[1] / 2, grid.dims[2] / 2));
    for (idx, &ins) in inside.iter().enumerate() {
        if !ins {
            continue;
        }
        let c = grid.coords(idx);
        let p = DVec3::from(grid.position(c[0], c[1], c[2])) - centre;
        n += 1;
        first += p;
        second[0] += p.x * p.x;
        second[1] += p.y * p.y;
        second[2] += p.z * p.z;
        second[3] += p.x * p.y;
        second[4] += p.y * p.z;
        second[5] += p.z * p.x;
    }
    if n == 0 {
        return Err(MeshError::NoVolume);
    }
    let nf = n as f64;
    let cm = first / nf;
    let own = h * h / 12.0; // a cube's own second moment per unit mass along an axis
    let xx = second[0] / nf - cm.x * cm.x + own;
    let yy = second[1] / nf - cm.y * cm.y + own;
    let zz = second[2] / nf - cm.z * cm.z + own;
    let xy = second[3] / nf - cm.x * cm.y;
    let yz = second[4] / nf - cm.y * cm.z;
    let zx = second[5] / nf - cm.z * cm.x;
    let volume = nf * cell;
    let mass = volume * rho;
    let inertia = [
        [yy + zz, -xy, -zx],
        [-xy, xx + zz, -yz],
        [-zx, -yz, xx + yy],
    ]
    .map(|r| r.map(|v| v * mass));
    Ok(MassProperties {
        volume_m3: volume,
        mass_kg: mass,
        center_of_mass_m: (cm + centre).to_array(),
        inertia_kg_m2: inertia,
        source: MassSource::InsideSamples {
            spacing_m: h as f32,
        },
    })
}
