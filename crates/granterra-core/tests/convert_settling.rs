//! The settling drag a converted patch's simulation applies while its bed packs
//! (`granterra_core::granular::material::SettlingDrag`): its units, its release, that objects
//! and a drag that is off are untouched, and that the conversion sets it.

mod convert_support;

use convert_support::*;
use glam::{Mat3, Quat, Vec3};
use granterra_core::convert::calibration::{Calibration, SETTLING_DRAG};
use granterra_core::convert::{ConvertError, ToGranulesOptions, to_granules};
use granterra_core::granular::material::{STANDARD_GRAVITY, SettlingDrag};
use granterra_core::granular::{Bedrock, GranularSim, Material, SimConfig};

const SCALE: f32 = 0.25;

fn open_sim(settling: SettlingDrag) -> GranularSim {
    GranularSim::new(SimConfig {
        body_capacity: 4,
        particle_capacity: 64,
        particle_scale_m: SCALE,
        origin_m: Vec3::ZERO,
        gravity_m_s2: Vec3::new(0.0, -STANDARD_GRAVITY, 0.0),
        bounds_min: Vec3::new(-20.0, -1.0, -20.0),
        bounds_max: Vec3::new(20.0, 400.0, 20.0),
        bedrock: Bedrock::None,
        walls: None,
        material: Material {
            settling,
            ..Material::default()
        },
    })
    .unwrap()
}

/// Eight particles on the corners of a unit cube: an object (more than four particles).
fn add_cube(sim: &mut GranularSim, at: Vec3) -> u32 {
    let offsets: Vec<Vec3> = (0..8)
        .map(|k| {
            Vec3::new(
                (k & 1) as f32 - 0.5,
                ((k >> 1) & 1) as f32 - 0.5,
                ((k >> 2) & 1) as f32 - 0.5,
            )
        })
        .collect();
    sim.add_object(
        &offsets,
        8.0,
        Mat3::from_diagonal(Vec3::splat(8.0 * 0.25 + 8.0 * 0.1)),
        at,
        Quat::IDENTITY,
        Vec3::ZERO,
        Vec3::ZERO,
    )
    .unwrap()
}

#[test]
fn a_falling_granule_reaches_the_terminal_speed_and_an_object_falls_freely() {
    // rate 2 / t0: terminal speed 1/2 diameter per t0; t0 = sqrt(s / g0) = 0.16 s.
    let drag = SettlingDrag {
        rate: 2.0,
        hold_frames: 1000,
        release_frames: 10,
    };
    let mut sim = open_sim(drag);
    let g = sim
        .add_granule(
            Vec3::new(0.0, 300.0, 0.0),
            Quat::IDENTITY,
            Vec3::ZERO,
            false,
        )
        .unwrap() as usize;
    let o = add_cube(&mut sim, Vec3::new(6.0, 300.0, 0.0)) as usize;
    let frames = 40; // 0.8 s = 5 t0: within 0.01% of the terminal speed
    for _ in 0..frames {
        sim.step_frame().unwrap();
    }
    let t0 = (SCALE / STANDARD_GRAVITY).sqrt();
    let terminal = 1.0 / (drag.rate * t0); // diameters per second
    // The stepper's own terminal speed: v = (v + g dt) f per substep, so v = g dt f / (1 - f),
    // `terminal (1 - rate dt / 2)` to first order.
    let f = f64::from(drag.factor(1, sim.dt(), SCALE));
    let g_sim = f64::from(STANDARD_GRAVITY / SCALE);
    let discrete = (g_sim * f64::from(sim.dt()) * f / (1.0 - f)) as f32;
    let b = &sim.state().bodies;
    let v = -b.velocity[g].y;
    assert!(
        (v / discrete - 1.0).abs() < 1e-3 && (v / terminal - 1.0).abs() < 1e-2,
        "granule at {v} d/s, terminal {terminal} d/s ({discrete} d/s in steps of {} s)",
        sim.dt()
    );
    let free = STANDARD_GRAVITY / SCALE * sim.sim_time_s() as f32;
    let vo = -b.velocity[o].y;
    assert!(
        (vo / free - 1.0).abs() < 1e-4,
        "object at {vo} d/s, free fall {free} d/s: objects are exempt"
    );
}

#[test]
fn the_drag_is_released_linearly_and_then_nothing_changes() {
    let d = SettlingDrag {
        rate: 1.0,
        hold_frames: 3,
        release_frames: 4,
    };
    let dt = 1e-4;
    let full = d.factor(1, dt, SCALE);
    assert!(full < 1.0);
    assert_eq!(d.factor(3, dt, SCALE), full);
    let per_s = (STANDARD_GRAVITY / SCALE).sqrt() as f64;
    for (k, ramp) in [(4u64, 0.75f64), (5, 0.5), (6, 0.25)] {
        let want = (-(per_s * ramp * dt as f64)).exp() as f32;
        assert_eq!(d.factor(k, dt, SCALE), want, "frame {k}");
    }
    assert_eq!(d.factor(7, dt, SCALE), 1.0);
    assert_eq!(d.factor(0, dt, SCALE), 1.0);
    assert_eq!(SettlingDrag::OFF.factor(1, dt, SCALE), 1.0);

    // A sim whose drag has been released steps like one that never had it: the same granule
    // dropped on the bedrock after the release, bit for bit.
    let run = |settling: SettlingDrag| {
        let mut sim = open_sim(settling);
        sim.add_granule(Vec3::new(0.0, 2.0, 0.0), Quat::IDENTITY, Vec3::ZERO, false)
            .unwrap();
        sim.add_granule(Vec3::new(0.3, 3.5, 0.2), Quat::IDENTITY, Vec3::ZERO, false)
            .unwrap();
        sim
    };
    let mut off = run(SettlingDrag::OFF);
    let mut on = run(d);
    for _ in 0..7 {
        on.step_frame().unwrap();
        off.step_frame().unwrap();
    }
    // The drag acted; from here on (released) the damped sim must step exactly like an
    // undamped one given its state.
    assert_ne!(on.state().bodies.position, off.state().bodies.position);
    *off.state_mut() = on.state().clone();
    off.sync_particles();
    on.sync_particles();
    for _ in 0..10 {
        on.step_frame().unwrap();
        off.step_frame().unwrap();
    }
    assert_eq!(on.state().bodies.position, off.state().bodies.position);
}

#[test]
fn a_drag_that_is_off_changes_nothing() {
    let run = |settling: SettlingDrag| {
        let mut sim = open_sim(settling);
        for k in 0..3 {
            sim.add_granule(
                Vec3::new(0.2 * k as f32, 1.0 + 1.5 * k as f32, -0.1 * k as f32),
                Quat::from_rotation_x(0.3 * k as f32),
                Vec3::new(0.5, -1.0, 0.0),
                false,
            )
            .unwrap();
        }
        add_cube(&mut sim, Vec3::new(0.0, 8.0, 0.0));
        for _ in 0..20 {
            sim.step_frame().unwrap();
        }
        sim.state().bodies.position.clone()
    };
    let plain = run(SettlingDrag::OFF);
    // Zero rate, or no frames: off, whatever the other numbers.
    for d in [
        SettlingDrag {
            rate: 0.0,
            hold_frames: 50,
            release_frames: 50,
        },
        SettlingDrag {
            rate: 5.0,
            hold_frames: 0,
            release_frames: 0,
        },
    ] {
        assert!(d.is_off());
        assert_eq!(run(d), plain, "{d:?}");
    }
    assert_ne!(run(SETTLING_DRAG), plain, "the calibrated drag acts");
}

#[test]
fn the_conversion_sets_its_drag_and_refuses_a_bad_one() {
    let hf = flat_terrain();
    let undamped = ToGranulesOptions {
        calibration: Calibration::undamped(),
        ..Default::default()
    };
    let plain = to_granules(&hf, &test_spec(), &undamped).unwrap();
    assert!(
        plain
            .sim_config(Material::default())
            .material
            .settling
            .is_off()
    );
    // The default conversion settles with the drag.
    let patch = to_granules(&hf, &test_spec(), &ToGranulesOptions::default()).unwrap();
    // The calibration's drag replaces the material's.
    let other = Material {
        settling: SettlingDrag {
            rate: 9.0,
            hold_frames: 1,
            release_frames: 1,
        },
        ..Material::default()
    };
    let cfg = patch.sim_config(other);
    assert_eq!(cfg.material.settling, SETTLING_DRAG);
    assert_eq!(
        Material::default().settling,
        SettlingDrag::OFF,
        "off in the presets"
    );
    let bad = ToGranulesOptions {
        calibration: Calibration {
            settling: SettlingDrag {
                rate: -1.0,
                ..SETTLING_DRAG
            },
            ..Calibration::default()
        },
        ..Default::default()
    };
    match to_granules(&hf, &test_spec(), &bad) {
        Err(ConvertError::InvalidParameter { field, .. }) => {
            assert_eq!(field, "calibration.settling.rate")
        }
        other => panic!("{other:?}"),
    }
    let mut m = Material::default();
    m.settling.rate = f32::NAN;
    let e = m.validate().unwrap_err().to_string();
    assert!(e.contains("material.settling.rate"), "{e}");
}
