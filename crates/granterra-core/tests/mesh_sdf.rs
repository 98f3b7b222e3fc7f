//! Signed distance field of meshes against analytic distances, and the sign's robustness to
//! holes, inside-out meshes, overlapping parts and grid-aligned geometry.

use granterra_core::mesh::{SignedDistanceField, TriMesh, cuboid, uv_sphere};

fn rotate(mesh: &TriMesh, axis: [f32; 3], angle: f32, offset: [f32; 3]) -> TriMesh {
    let q = glam::Quat::from_axis_angle(glam::Vec3::from(axis).normalize(), angle);
    TriMesh {
        positions: mesh
            .positions
            .iter()
            .map(|&p| (q * glam::Vec3::from(p) + glam::Vec3::from(offset)).to_array())
            .collect(),
        triangles: mesh.triangles.clone(),
    }
}

/// Exact signed distance to an axis-aligned box of half extents `h` centred on the origin.
fn box_sdf(p: glam::DVec3, h: glam::DVec3) -> f64 {
    let q = p.abs() - h;
    q.max(glam::DVec3::ZERO).length() + q.max_element().min(0.0)
}

fn sample_pos(sdf: &SignedDistanceField, idx: usize) -> glam::DVec3 {
    let c = sdf.grid.coords(idx);
    glam::DVec3::from(sdf.grid.position(c[0], c[1], c[2]))
}

#[test]
fn sphere_distance_matches_analytic() {
    let r = 0.5f64;
    let mesh = uv_sphere(r as f32, 96, 48);
    let s = 0.02;
    let sdf = SignedDistanceField::build(&mesh, s, 2).unwrap();
    // Faceting: the mesh lies inside the sphere by at most the chord sagitta.
    let sagitta = r * (1.0 - (std::f64::consts::PI / 48.0).cos());
    let mut worst_near = 0.0f64;
    let mut worst_far = 0.0f64;
    for idx in 0..sdf.grid.len() {
        let p = sample_pos(&sdf, idx);
        let exact = p.length() - r;
        let got = f64::from(sdf.values[idx]);
        let err = (got - exact).abs();
        if exact.abs() < 2.0 * f64::from(s) {
            worst_near = worst_near.max(err);
        } else {
            worst_far = worst_far.max(err);
        }
        if exact.abs() > sagitta + 1e-6 {
            assert_eq!(sdf.inside[idx], exact < 0.0, "sign wrong at {p:?}");
        }
    }
    println!(
        "sphere: worst error near {worst_near:.5} m, far {worst_far:.5} m, sagitta {sagitta:.5}"
    );
    assert!(
        worst_near <= sagitta + 1e-5,
        "near-surface error {worst_near}"
    );
    assert!(
        worst_far <= sagitta + 0.01 * f64::from(s),
        "far-field error {worst_far}"
    );
}

#[test]
fn grid_aligned_box_distance_and_sign_are_exact() {
    // The grid is centred on the box, so samples lie exactly on its faces and grid lines run
    // exactly along its edges: the tie-breaking must still give a consistent sign.
    let h = glam::DVec3::new(0.5, 0.3, 0.4);
    let mesh = cuboid([1.0, 0.6, 0.8]);
    let sdf = SignedDistanceField::build(&mesh, 0.05, 2).unwrap();
    let mut on_surface = 0;
    for idx in 0..sdf.grid.len() {
        let p = sample_pos(&sdf, idx);
        let exact = box_sdf(p, h);
        let got = f64::from(sdf.values[idx]);
        if exact.abs() < 1e-6 {
            on_surface += 1;
            assert!(got.abs() < 1e-6, "surface sample {p:?} has distance {got}");
            continue;
        }
        assert_eq!(sdf.inside[idx], exact < 0.0, "sign wrong at {p:?}");
        assert!(
            (got - exact).abs() < 1e-5,
            "distance at {p:?}: {got} vs {exact}"
        );
    }
    assert!(
        on_surface > 100,
        "expected samples exactly on the faces, got {on_surface}"
    );
}

#[test]
fn rotated_box_distance_matches_analytic() {
    let h = glam::DVec3::new(0.35, 0.2, 0.5);
    let angle = 0.7f32;
    let axis = [0.3f32, 1.0, 0.2];
    let offset = [0.11f32, -0.07, 0.23];
    let mesh = rotate(&cuboid([0.7, 0.4, 1.0]), axis, angle, offset);
    let sdf = SignedDistanceField::build(&mesh, 0.03, 2).unwrap();
    let q = glam::DQuat::from_axis_angle(
        glam::DVec3::from(axis.map(f64::from)).normalize(),
        f64::from(angle),
    );
    let off = glam::DVec3::from(offset.map(f64::from));
    let mut worst = 0.0f64;
    for idx in 0..sdf.grid.len() {
        let p = sample_pos(&sdf, idx);
        let exact = box_sdf(q.inverse() * (p - off), h);
        let got = f64::from(sdf.values[idx]);
        if exact.abs() > 1e-5 {
            assert_eq!(sdf.inside[idx], exact < 0.0, "sign wrong at {p:?}");
        }
        worst = worst.max((got - exact).abs());
    }
    println!("rotated box: worst distance error {worst:.2e} m");
    assert!(worst < 1e-4, "worst error {worst}");
}

#[test]
fn sign_survives_small_holes() {
    let r = 0.5f64;
    let sphere = uv_sphere(r as f32, 48, 24);
    let s = 0.025f32;
    // One triangle removed, then a hole of a whole quad strip segment (4 triangles).
    for removed in [vec![500usize], vec![700, 701, 702, 703]] {
        let mut holed = sphere.clone();
        let mut sorted = removed.clone();
        sorted.sort_unstable_by(|a, b| b.cmp(a));
        for t in sorted {
            holed.triangles.remove(t);
        }
        assert!(!holed.welded().is_closed());
        let sdf = SignedDistanceField::build(&holed, s, 2).unwrap();
        let stats = sdf.sign_stats;
        assert!(
            stats.abstained_lines.iter().sum::<usize>() > 0,
            "lines through the hole must abstain: {stats:?}"
        );
        let mut wrong = 0;
        for idx in 0..sdf.grid.len() {
            let p = sample_pos(&sdf, idx);
            let exact = p.length() - r;
            if exact.abs() > f64::from(s) && sdf.inside[idx] != (exact < 0.0) {
                wrong += 1;
            }
        }
        println!(
            "hole of {} triangles: {stats:?}, wrong signs {wrong}",
            removed.len()
        );
        assert_eq!(
            wrong, 0,
            "samples farther than a spacing from the surface got the wrong sign"
        );
    }
}

#[test]
fn inside_out_and_overlapping_meshes_are_solid() {
    let a = uv_sphere(0.4, 32, 16);
    // Inside out as a whole.
    let flipped = TriMesh {
        positions: a.positions.clone(),
        triangles: a.triangles.iter().map(|t| [t[0], t[2], t[1]]).collect(),
    };
    // Two overlapping closed spheres in one mesh (winding number 2 where they overlap).
    let b = a.transformed(1.0, [0.3, 0.0, 0.0]);
    let mut union = a.clone();
    let base = union.positions.len() as u32;
    union.positions.extend(&b.positions);
    union
        .triangles
        .extend(b.triangles.iter().map(|t| t.map(|i| i + base)));
    let s = 0.04f32;
    for (name, mesh, centres) in [
        ("inside-out", &flipped, vec![glam::DVec3::ZERO]),
        (
            "overlapping",
            &union,
            vec![glam::DVec3::ZERO, glam::DVec3::new(0.3, 0.0, 0.0)],
        ),
    ] {
        let sdf = SignedDistanceField::build(mesh, s, 2).unwrap();
        for idx in 0..sdf.grid.len() {
            let p = sample_pos(&sdf, idx);
            let d = centres
                .iter()
                .map(|c| (p - *c).length() - 0.4)
                .fold(f64::INFINITY, f64::min);
            if d.abs() > f64::from(s) {
                assert_eq!(sdf.inside[idx], d < 0.0, "{name}: sign wrong at {p:?}");
            }
        }
    }
}

#[test]
fn narrow_band_field_clamps_far_samples() {
    let mesh = cuboid([1.0, 1.0, 1.0]);
    let s = 0.05;
    let sdf = SignedDistanceField::build_narrow_band(&mesh, s, 2).unwrap();
    let band = sdf.exact_band_m;
    let centre = sdf.grid.dims.map(|n| n / 2);
    let v = sdf.get(centre[0], centre[1], centre[2]);
    assert!(sdf.inside[sdf.grid.index(centre[0], centre[1], centre[2])]);
    assert!((v + band).abs() < 1e-6, "deep sample holds -band, got {v}");
    // Interpolation at a point on a face is close to zero.
    assert!(sdf.sample([0.5, 0.013, -0.021]).abs() < 1e-3);
}
