//! Shared set-ups of the granular tests.

#![allow(dead_code)]

use glam::{Quat, Vec3};
use granterra_core::granular::{Bedrock, GranularSim, MaterialSpec, SimConfig};

/// Places a granule face-down at rest on a plane rising `theta_deg` along -x and returns how
/// far it moves between 1 s and 3 s (diameters).
pub fn drift_on_incline(theta_deg: f32, material: &MaterialSpec) -> f32 {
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
