//! Generated meshes: the barrel asset and simple closed shapes (box, cylinder, sphere), all
//! closed, outward-oriented and centred on the origin with y up.

use super::TriMesh;
use std::f64::consts::TAU;

/// Shape of the generated barrel ([`barrel`]).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct BarrelParams {
    /// Height from head to head (metres; default 0.9).
    pub height_m: f32,
    /// Diameter at the bilge, the widest point half-way up (metres; default 0.6).
    pub bilge_diameter_m: f32,
    /// Diameter of the two heads (metres; default 0.5).
    pub head_diameter_m: f32,
    /// Number of staves, the flat planks around the barrel (default 20).
    pub staves: usize,
    /// Rows of vertices along the height that shape the bulge (default 16).
    pub rows: usize,
}

impl Default for BarrelParams {
    fn default() -> Self {
        Self {
            height_m: 0.9,
            bilge_diameter_m: 0.6,
            head_diameter_m: 0.5,
            staves: 20,
            rows: 16,
        }
    }
}

/// A closed barrel: `staves` flat staves that bulge parabolically from the heads to the bilge,
/// closed by two flat heads. Centred on the origin, axis along y.
pub fn barrel(params: &BarrelParams) -> TriMesh {
    let h = f64::from(params.height_m);
    let r_head = 0.5 * f64::from(params.head_diameter_m);
    let r_bilge = 0.5 * f64::from(params.bilge_diameter_m);
    let rows = params.rows.max(2);
    let profile: Vec<(f64, f64)> = (0..=rows)
        .map(|i| {
            let u = 2.0 * i as f64 / rows as f64 - 1.0; // -1 .. 1
            (r_head + (r_bilge - r_head) * (1.0 - u * u), 0.5 * h * u)
        })
        .collect();
    revolve(&profile, params.staves.max(3))
}

/// An axis-aligned box of the given side lengths (metres), centred on the origin.
pub fn cuboid(size_m: [f32; 3]) -> TriMesh {
    let h = size_m.map(|s| 0.5 * s);
    let positions: Vec<[f32; 3]> = (0..8)
        .map(|i| {
            [
                if i & 1 == 0 { -h[0] } else { h[0] },
                if i & 2 == 0 { -h[1] } else { h[1] },
                if i & 4 == 0 { -h[2] } else { h[2] },
            ]
        })
        .collect();
    // Two triangles per face, counter-clockwise seen from outside.
    let triangles = vec![
        [0, 4, 6],
        [0, 6, 2], // -x
        [1, 3, 7],
        [1, 7, 5], // +x
        [0, 1, 5],
        [0, 5, 4], // -y
        [2, 6, 7],
        [2, 7, 3], // +y
        [0, 2, 3],
        [0, 3, 1], // -z
        [4, 5, 7],
        [4, 7, 6], // +z
    ];
    TriMesh {
        positions,
        triangles,
    }
}

/// A closed cylinder (a prism on a regular `segments`-gon inscribed in the circle), axis
/// along y, centred on the origin.
pub fn cylinder(radius_m: f32, height_m: f32, segments: usize) -> TriMesh {
    let (r, h) = (f64::from(radius_m), f64::from(height_m));
    revolve(&[(r, -0.5 * h), (r, 0.5 * h)], segments.max(3))
}

/// A UV sphere with `segments` around and `rings` from pole to pole, vertices on the sphere.
pub fn uv_sphere(radius_m: f32, segments: usize, rings: usize) -> TriMesh {
    let r = f64::from(radius_m);
    let rings = rings.max(2);
    let profile: Vec<(f64, f64)> = (0..=rings)
        .map(|i| {
            let theta = std::f64::consts::PI * (1.0 - i as f64 / rings as f64);
            let radius = if i == 0 || i == rings {
                0.0
            } else {
                r * theta.sin()
            };
            (radius, r * theta.cos())
        })
        .collect();
    revolve(&profile, segments.max(3))
}

/// Surface of revolution about y of a profile `(radius, y)` running from bottom to top. An end
/// of radius zero is a pole; an end of non-zero radius is closed by a flat cap.
fn revolve(profile: &[(f64, f64)], segments: usize) -> TriMesh {
    let mut positions: Vec<[f32; 3]> = Vec::new();
    let mut triangles: Vec<[u32; 3]> = Vec::new();
    let first = profile[0];
    let last = profile[profile.len() - 1];
    let ring_pts: Vec<(f64, f64)> = profile.iter().copied().filter(|p| p.0 > 0.0).collect();
    let bottom = positions.len() as u32;
    positions.push([0.0, first.1 as f32, 0.0]);
    let ring_start = positions.len() as u32;
    for &(r, y) in &ring_pts {
        for j in 0..segments {
            let phi = TAU * j as f64 / segments as f64;
            positions.push([(r * phi.cos()) as f32, y as f32, (r * phi.sin()) as f32]);
        }
    }
    let top = positions.len() as u32;
    positions.push([0.0, last.1 as f32, 0.0]);
    let seg = segments as u32;
    let v = |ring: usize, j: usize| ring_start + ring as u32 * seg + (j % segments) as u32;
    for j in 0..segments {
        triangles.push([bottom, v(0, j), v(0, j + 1)]);
    }
    for i in 0..ring_pts.len() - 1 {
        for j in 0..segments {
            let (a, b, c, d) = (v(i, j), v(i + 1, j), v(i + 1, j + 1), v(i, j + 1));
            triangles.push([a, b, c]);
            triangles.push([a, c, d]);
        }
    }
    let lr = ring_pts.len() - 1;
    for j in 0..segments {
        triangles.push([top, v(lr, j + 1), v(lr, j)]);
    }
    TriMesh {
        positions,
        triangles,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::mesh::mass_properties;

    #[test]
    fn generated_shapes_are_closed_and_outward() {
        for mesh in [
            barrel(&BarrelParams::default()),
            cuboid([1.0, 2.0, 3.0]),
            cylinder(0.5, 1.0, 32),
            uv_sphere(1.0, 32, 16),
        ] {
            mesh.validate("generated").unwrap();
            assert!(mesh.is_closed());
            assert!(mesh.signed_volume() > 0.0);
            let m = mass_properties(&mesh, 1.0).unwrap();
            assert!((m.volume_m3 - mesh.signed_volume()).abs() < 1e-9);
        }
    }
}
