//! One granule resting face-down on an inclined bedrock plane: the tetrahedron of touching
//! spheres is round enough to tip over an edge on a 30 degree slope (its centroid stands 0.70
//! diameters above the plane, 0.29 from the nearest edge of its contact triangle), so only a
//! static rolling resistance holds it there; the sand preset's elastic-plastic rolling spring
//! does (docs/dem-repose.md).

use glam::{Quat, Vec3};
use granterra_core::granular::{Bedrock, GranularSim, MaterialSpec, SimConfig};

/// Places a granule face-down at rest on a plane rising `theta_deg` along -x and returns how
/// far it moves between 1 s and 3 s (diameters).
fn drift_on_incline(theta_deg: f32, material: MaterialSpec) -> f32 {
    let t = theta_deg.to_radians().tan();
    let (width, depth, cell) = (41usize, 41usize, 1.0f32);
    let origin = [-20.0f32, -20.0];
    let mut heights = vec![0.0; width * depth];
    for k in 0..depth {
        for i in 0..width {
            heights[k * width + i] = 25.0 - t * (origin[0] + i as f32 * cell);
        }
    }
    let mut sim = GranularSim::new(SimConfig {
        body_capacity: 1,
        particle_capacity: 4,
        particle_scale_m: 0.05,
        origin_m: Vec3::ZERO,
        gravity_m_s2: Vec3::new(0.0, -9.80665, 0.0),
        bounds_min: Vec3::new(-20.0, -1.0, -20.0),
        bounds_max: Vec3::new(20.0, 50.0, 20.0),
        bedrock: Bedrock::Grid {
            origin,
            cell,
            width,
            depth,
            heights,
        },
        walls: None,
        material: material.resolve().unwrap(),
    })
    .unwrap();
    // The face opposite the particle at body offset (1, 1, 1)/sqrt(8) lies on the plane: the
    // centroid is 0.204 diameters above the face, plus a radius.
    let up = Vec3::new(t, 1.0, 0.0).normalize();
    let q = Quat::from_rotation_arc(Vec3::ONE.normalize(), up);
    let x = Vec3::new(0.0, 25.0, 0.0) + up * 0.703;
    sim.add_granule(x, q, Vec3::ZERO, false).unwrap();
    let mut run = |frames: usize| {
        for _ in 0..frames {
            sim.wake();
            sim.step_frame().unwrap();
        }
        sim.state().bodies.position[0]
    };
    let a = run(50);
    let b = run(100);
    a.distance(b)
}

#[test]
fn sand_granule_holds_on_a_thirty_degree_incline() {
    let d = drift_on_incline(30.0, MaterialSpec::default());
    println!("sand on 30 degrees: moved {d:.6} diameters in 2 s");
    assert!(d < 1e-3, "moved {d} diameters");
}

#[test]
fn without_rolling_resistance_a_granule_tips_down_thirty_degrees_but_holds_twenty() {
    let m = MaterialSpec {
        rolling_friction: Some(0.0),
        ..MaterialSpec::default()
    };
    let steep = drift_on_incline(30.0, m.clone());
    let gentle = drift_on_incline(20.0, m);
    println!("no rolling resistance: moved {steep:.3} d on 30 degrees, {gentle:.6} d on 20");
    assert!(steep > 1.0, "moved {steep} diameters on 30 degrees");
    assert!(gentle < 1e-3, "moved {gentle} diameters on 20 degrees");
}

#[test]
fn sand_granule_slides_or_tips_down_fifty_degrees() {
    // Above the friction angle (mu = 1) nothing holds it.
    let d = drift_on_incline(50.0, MaterialSpec::default());
    println!("sand on 50 degrees: moved {d:.3} diameters in 2 s");
    assert!(d > 1.0, "moved {d} diameters");
}
