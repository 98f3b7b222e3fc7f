//! Free flight with no gravity and no boundaries: colliding granules conserve linear and
//! angular momentum (pair forces are computed from both sides with exactly mirrored arithmetic).

use glam::{Mat3, Quat, Vec3};
use granterra_core::granular::lab::SplitMix64;
use granterra_core::granular::{Bedrock, GranularSim, MaterialSpec, Preset, ShearModel, SimConfig};

fn totals(s: &GranularSim) -> (Vec3, Vec3, f32) {
    let b = &s.state().bodies;
    let mut p = Vec3::ZERO;
    let mut l = Vec3::ZERO;
    let mut scale = 0.0;
    for i in 0..b.len() {
        p += b.momentum[i];
        l += b.position[i].cross(b.momentum[i]) + b.angular_momentum[i];
        scale += b.momentum[i].length();
    }
    (p, l, scale)
}

fn run(shear: ShearModel) {
    let material = MaterialSpec {
        shear_model: Some(shear),
        ..MaterialSpec::preset(Preset::Gravel)
    }
    .resolve()
    .unwrap();
    let mut s = GranularSim::new(SimConfig {
        body_capacity: 64,
        particle_capacity: 256 + 8,
        particle_scale_m: 0.05,
        origin_m: Vec3::ZERO,
        gravity_m_s2: Vec3::ZERO,
        bounds_min: Vec3::splat(-6.0),
        bounds_max: Vec3::splat(6.0),
        bedrock: Bedrock::None,
        walls: None,
        material,
    })
    .unwrap();
    let mut rng = SplitMix64::new(7);
    // A 4x4x3 cloud of granules converging on the centre, plus one small object.
    for ix in 0..4 {
        for iy in 0..3 {
            for iz in 0..4 {
                let p = Vec3::new(ix as f32 - 1.5, iy as f32 - 1.0, iz as f32 - 1.5) * 2.3;
                let v = -p * 0.4
                    + Vec3::new(
                        rng.next_f32() - 0.5,
                        rng.next_f32() - 0.5,
                        rng.next_f32() - 0.5,
                    );
                s.add_granule(p, rng.rotation(), v * 5.0, false).unwrap();
            }
        }
    }
    let offs: Vec<Vec3> = (0..8)
        .map(|k| Vec3::new((k & 1) as f32, ((k >> 1) & 1) as f32, (k >> 2) as f32) - 0.5)
        .collect();
    s.add_object(
        &offs,
        16.0,
        Mat3::from_diagonal(Vec3::splat(8.0)),
        Vec3::new(0.0, 9.0, 0.0),
        Quat::IDENTITY,
        Vec3::new(0.0, -0.6, 0.0),
        Vec3::new(0.0, 0.0, 2.0),
    )
    .unwrap();
    let (p0, l0, scale) = totals(&s);
    let mut max_contacts = 0;
    for _ in 0..60 {
        for _ in 0..s.substeps_per_frame() {
            max_contacts += s.substep().unwrap().contacts;
        }
        let (p, l, _) = totals(&s);
        assert!(
            (p - p0).length() < 2e-5 * scale,
            "{shear:?}: momentum {p0} -> {p}"
        );
        assert!(
            (l - l0).length() < 1e-4 * scale * 6.0,
            "{shear:?}: angular momentum {l0} -> {l}"
        );
    }
    assert!(
        max_contacts > 5000,
        "the bodies must actually collide ({max_contacts} contact-substeps)"
    );
}

#[test]
fn free_flight_conserves_momentum_bell() {
    run(ShearModel::Bell);
}

#[test]
fn free_flight_conserves_momentum_spring() {
    run(ShearModel::Spring);
}
