//! Mass properties from the mesh volume against closed-form solids, and the fallback for an
//! open mesh.

use granterra_core::mesh::{MassSource, TriMesh, cuboid, cylinder, mass_properties};

fn rel(a: f64, b: f64) -> f64 {
    (a - b).abs() / b.abs().max(1e-12)
}

fn rotate(mesh: &TriMesh, q: glam::Quat) -> TriMesh {
    TriMesh {
        positions: mesh
            .positions
            .iter()
            .map(|&p| (q * glam::Vec3::from(p)).to_array())
            .collect(),
        triangles: mesh.triangles.clone(),
    }
}

#[test]
fn box_mass_properties_match_formulas() {
    let (a, b, c) = (0.4f64, 0.7, 1.3);
    let rho = 500.0f32;
    let offset = [1.0f32, 2.0, -3.0];
    let mesh = cuboid([a as f32, b as f32, c as f32]).transformed(1.0, offset);
    let m = mass_properties(&mesh, rho).unwrap();
    assert_eq!(m.source, MassSource::ClosedMesh);
    let mass = a * b * c * f64::from(rho);
    assert!(rel(m.volume_m3, a * b * c) < 1e-3);
    assert!(rel(m.mass_kg, mass) < 1e-3);
    for (got, want) in m.center_of_mass_m.iter().zip(offset) {
        assert!((got - f64::from(want)).abs() < 1e-5);
    }
    let expect = [
        mass * (b * b + c * c) / 12.0,
        mass * (a * a + c * c) / 12.0,
        mass * (a * a + b * b) / 12.0,
    ];
    for k in 0..3 {
        assert!(rel(m.inertia_kg_m2[k][k], expect[k]) < 1e-3, "I{k}{k}");
        for l in 0..3 {
            if k != l {
                assert!(
                    m.inertia_kg_m2[k][l].abs() < 1e-6 * expect[0],
                    "I{k}{l} not zero"
                );
            }
        }
    }
}

#[test]
fn rotated_box_inertia_is_rotated() {
    let (a, b, c) = (0.5f64, 0.2, 0.9);
    let q = glam::Quat::from_euler(glam::EulerRot::YXZ, 0.4, -0.9, 0.25);
    let mesh = rotate(&cuboid([a as f32, b as f32, c as f32]), q);
    let m = mass_properties(&mesh, 1000.0).unwrap();
    let mass = a * b * c * 1000.0;
    let body = glam::DMat3::from_diagonal(glam::DVec3::new(
        mass * (b * b + c * c) / 12.0,
        mass * (a * a + c * c) / 12.0,
        mass * (a * a + b * b) / 12.0,
    ));
    let r = glam::DMat3::from_quat(q.as_dquat());
    let world = r * body * r.transpose();
    let scale = body.x_axis.x;
    for k in 0..3 {
        for l in 0..3 {
            let got = m.inertia_kg_m2[k][l];
            let want = world.col(l)[k];
            assert!(
                (got - want).abs() < 1e-3 * scale,
                "I{k}{l}: {got} vs {want}"
            );
        }
    }
}

#[test]
fn cylinder_mass_properties_match_formulas() {
    let (r, h) = (0.3f64, 0.9);
    let rho = 700.0f32;
    // 1024 segments: the inscribed polygon's area is within 1e-5 of the circle's.
    let mesh = cylinder(r as f32, h as f32, 1024);
    let m = mass_properties(&mesh, rho).unwrap();
    assert_eq!(m.source, MassSource::ClosedMesh);
    let v = std::f64::consts::PI * r * r * h;
    let mass = v * f64::from(rho);
    assert!(rel(m.volume_m3, v) < 1e-3);
    assert!(rel(m.mass_kg, mass) < 1e-3);
    let axial = mass * r * r / 2.0;
    let transverse = mass * (3.0 * r * r + h * h) / 12.0;
    assert!(rel(m.inertia_kg_m2[1][1], axial) < 1e-3);
    assert!(rel(m.inertia_kg_m2[0][0], transverse) < 1e-3);
    assert!(rel(m.inertia_kg_m2[2][2], transverse) < 1e-3);
    assert!(m.center_of_mass_m.iter().all(|c| c.abs() < 1e-6));
}

#[test]
fn inside_out_mesh_has_positive_mass() {
    let mesh = cuboid([1.0, 2.0, 0.5]);
    let flipped = TriMesh {
        positions: mesh.positions.clone(),
        triangles: mesh.triangles.iter().map(|t| [t[0], t[2], t[1]]).collect(),
    };
    let m = mass_properties(&flipped, 2.0).unwrap();
    assert!(rel(m.mass_kg, 2.0) < 1e-9);
    assert!(m.inertia_kg_m2[0][0] > 0.0);
}

#[test]
fn open_mesh_falls_back_to_inside_samples() {
    let (r, h) = (0.3f64, 0.9);
    let mut mesh = cylinder(r as f32, h as f32, 64);
    mesh.triangles.remove(3); // one triangle of the bottom cap
    let m = mass_properties(&mesh, 1000.0).unwrap();
    let MassSource::InsideSamples { spacing_m } = m.source else {
        panic!(
            "an open mesh must fall back to sample integration, got {:?}",
            m.source
        );
    };
    assert!(spacing_m > 0.0);
    let v = mesh_volume_closed(r, h, 64);
    println!(
        "open cylinder: volume {} vs {} (spacing {spacing_m} m)",
        m.volume_m3, v
    );
    assert!(rel(m.volume_m3, v) < 0.03, "volume {}", m.volume_m3);
    let axial = m.mass_kg * r * r / 2.0;
    assert!(rel(m.inertia_kg_m2[1][1], axial) < 0.05);
    assert!(m.center_of_mass_m.iter().all(|c| c.abs() < 0.01));
}

/// Volume of the closed 64-gon prism.
fn mesh_volume_closed(r: f64, h: f64, n: usize) -> f64 {
    let area = 0.5 * n as f64 * r * r * (std::f64::consts::TAU / n as f64).sin();
    area * h
}

#[test]
fn non_manifold_closed_mesh_integrates_exactly() {
    // Two unit cubes sharing one edge: that edge has four triangles, yet every edge is used
    // as often in one direction as in the other, so the mesh bounds a solid.
    let a = cuboid([1.0, 1.0, 1.0]);
    let b = a.transformed(1.0, [1.0, 1.0, 0.0]);
    let mut both = a.clone();
    both.positions.extend(&b.positions);
    both.triangles
        .extend(b.triangles.iter().map(|t| t.map(|i| i + 8)));
    let welded = both.welded();
    assert_eq!(
        welded.positions.len(),
        14,
        "the shared edge's two vertices merge"
    );
    assert!(welded.is_closed());
    let m = mass_properties(&both, 1.0).unwrap();
    assert_eq!(m.source, MassSource::ClosedMesh);
    assert!(rel(m.mass_kg, 2.0) < 1e-9);
    for (got, want) in m.center_of_mass_m.iter().zip([0.5, 0.5, 0.0]) {
        assert!((got - want).abs() < 1e-9);
    }
    // Each cube: own inertia 1/6 about its centre, plus the parallel-axis term.
    let ixx = 2.0 * (1.0 / 6.0 + 0.25);
    assert!(rel(m.inertia_kg_m2[0][0], ixx) < 1e-9);
    assert!(rel(m.inertia_kg_m2[2][2], 2.0 * (1.0 / 6.0 + 0.5)) < 1e-9);
    assert!(rel(m.inertia_kg_m2[0][1], -2.0 * 0.25) < 1e-9);
}

#[test]
fn invalid_density_is_an_error() {
    let mesh = cuboid([1.0, 1.0, 1.0]);
    for bad in [0.0, -1.0, f32::NAN, f32::INFINITY] {
        let e = mass_properties(&mesh, bad).unwrap_err();
        assert!(e.to_string().contains("density"), "{e}");
    }
}
