//! Objects off any patch: rigid bodies falling and resting on the heightfield (flat and
//! sloped) without sinking or jitter, the contact prediction asking for a patch before the
//! contact, a full pool leaving the object on the heightfield with an event, the particle
//! scale chosen by the camera's distance, and the world's option checks.

use std::path::{Path, PathBuf};

use glam::{Quat, Vec3};
use granterra_core::granular::CpuBackend;
use granterra_core::heightfield::Heightfield;
use granterra_core::manager::{ManagerSettings, PatchState};
use granterra_core::mesh::{cuboid, mass_properties, uv_sphere};
use granterra_core::metrics::Event;
use granterra_core::scene::Scene;
use granterra_core::world::*;

const SURFACE: f32 = 3.0;

/// A folder of this test process for meshes.
fn dir() -> PathBuf {
    let d = std::env::temp_dir().join(format!("granterra-world-objects-{}", std::process::id()));
    std::fs::create_dir_all(&d).unwrap();
    d
}

fn cube_obj(side: f32) -> PathBuf {
    let p = dir().join(format!("cube-{side}.obj"));
    cuboid([side; 3]).write_obj(&p, "test cube").unwrap();
    p
}

fn scene(text: &str) -> Scene {
    Scene::parse(text, Path::new("world-test.toml"), &dir()).unwrap()
}

/// Flat terrain of 40 x 40 samples at 0.5 m (20 m square) at SURFACE.
const FLAT: &str = r#"
[terrain.generate]
kind = "flat"
size = [40, 40]
cell_size_m = 0.5
base_m = 3.0
"#;

/// A pool of one 5 m patch of 0.25 m particles, 0.75 m deep, asked for 0.5 s ahead.
const POOL_OF_ONE: &str = "[manager]
pool_size = 1
patch_size_m = 5.0
patch_depth_m = 0.75
lookahead_s = 0.5
particle_scale_m = 0.25
revert_after_s = 60.0
";

fn fast_settings(scene: &Scene) -> ManagerSettings {
    let mut cfg = scene.manager.settings.clone();
    cfg.conversion.settle_frames = 20;
    cfg.revert.resolution = [128, 128];
    cfg.pool.grid_height_m = 2.5;
    cfg.step.rest_speed = Some(0.05);
    cfg.step.rest_time_s = Some(0.2);
    cfg
}

fn kinds(events: &[Event], kind: &str) -> Vec<Event> {
    events.iter().filter(|e| e.kind == kind).cloned().collect()
}

fn field<'a>(e: &'a Event, key: &str) -> &'a serde_json::Value {
    e.fields.get(key).unwrap_or(&serde_json::Value::Null)
}

fn shape_of(mesh: &granterra_core::mesh::TriMesh, density: f32) -> RigidShape {
    RigidShape::from_mesh(mesh, &mass_properties(mesh, density).unwrap())
}

#[test]
fn a_cube_dropped_on_flat_ground_comes_to_rest_on_it_without_sinking_or_jitter() {
    let hf = Heightfield::from_vec(40, 40, 0.5, vec![SURFACE; 1600]).unwrap();
    let mesh = cuboid([1.0; 3]);
    let shape = shape_of(&mesh, 700.0);
    assert!((shape.mass_kg - 700.0).abs() < 1e-2, "{}", shape.mass_kg);
    let params = RigidParams::default();
    // Dropped from 2 m with a tilt and a spin, so it lands on an edge and has to settle.
    let tilt = Quat::from_rotation_z(0.3) * Quat::from_rotation_x(0.2);
    let mut body = RigidBody::new(
        &shape,
        Vec3::new(10.0, SURFACE + 2.5, 10.0),
        tilt,
        Vec3::new(0.5, 0.0, 0.0),
        Vec3::new(0.0, 1.0, 0.0),
    );
    let mut frames = 0;
    let mut deepest = 0.0f32;
    while !body.at_rest && frames < 500 {
        body.step(&shape, &hf, &params, 0.02);
        deepest = deepest.max(body.penetration(&shape, &hf));
        frames += 1;
    }
    assert!(body.at_rest, "not at rest after {frames} frames: {body:?}");
    let faces_up = [Vec3::X, Vec3::Y, Vec3::Z]
        .iter()
        .map(|a| (body.orientation * *a).y.abs())
        .fold(0.0f32, f32::max);
    println!(
        "cube at rest after {:.2} s: centre {:.4} m above ground, deepest penetration {:.4} m (in flight {deepest:.4}), a face up within {:.2} degrees",
        frames as f32 * 0.02,
        body.position.y - SURFACE,
        body.penetration(&shape, &hf),
        faces_up.acos().to_degrees()
    );
    // Lies on a face: its centre half a side above the ground, sunk a few millimetres.
    assert!(faces_up > 0.999, "not on a face: {faces_up}");
    let height = body.position.y - SURFACE;
    assert!(
        (height - 0.5).abs() < 0.01,
        "centre {height} m above ground (0.5 expected)"
    );
    assert!(body.penetration(&shape, &hf) < 0.01, "sinks");
    assert!(deepest < 0.15, "deepest penetration at impact {deepest} m");
    // At rest it stays exactly put: no jitter, no creep.
    let pose = (body.position, body.orientation);
    for _ in 0..100 {
        body.step(&shape, &hf, &params, 0.02);
    }
    assert_eq!((body.position, body.orientation), pose);
}

#[test]
fn a_cube_rests_on_a_slope_gentler_than_its_friction_and_a_ball_rolls_down_a_steeper_one() {
    // 15 degrees down towards -x: friction 0.7 > tan 15 = 0.27 holds a cube.
    let slope = |deg: f32| {
        let t = deg.to_radians().tan();
        let d: Vec<f32> = (0..80 * 40)
            .map(|i| SURFACE + t * 0.5 * (i % 80) as f32)
            .collect();
        Heightfield::from_vec(80, 40, 0.5, d).unwrap()
    };
    let hf = slope(15.0);
    let shape = shape_of(&cuboid([1.0; 3]), 700.0);
    let params = RigidParams::default();
    let start = Vec3::new(20.0, 0.0, 10.0);
    let ground = hf.sample_bilinear(start.x, start.z);
    let mut body = RigidBody::new(
        &shape,
        start + Vec3::new(0.0, ground + 1.0, 0.0),
        Quat::from_rotation_z(15f32.to_radians()),
        Vec3::ZERO,
        Vec3::ZERO,
    );
    let mut frames = 0;
    let mut touched_at = None;
    while !body.at_rest && frames < 500 {
        if body.step(&shape, &hf, &params, 0.02) && touched_at.is_none() {
            touched_at = Some(body.position);
        }
        frames += 1;
    }
    assert!(body.at_rest, "cube on 15 degrees not at rest: {body:?}");
    let slid = body.position.distance(touched_at.unwrap());
    println!(
        "cube on 15 degrees: at rest after {:.2} s, moved {slid:.3} m after touching, penetration {:.4} m",
        frames as f32 * 0.02,
        body.penetration(&shape, &hf)
    );
    assert!(slid < 0.15, "slid {slid} m");
    assert!(body.penetration(&shape, &hf) < 0.02);

    // A ball on 30 degrees rolls down (and does not come to rest while on the slope).
    let hf = slope(30.0);
    let ball = shape_of(&uv_sphere(0.4, 24, 12), 700.0);
    let g = hf.sample_bilinear(30.0, 10.0);
    let mut body = RigidBody::new(
        &ball,
        Vec3::new(30.0, g + 0.45, 10.0),
        Quat::IDENTITY,
        Vec3::ZERO,
        Vec3::ZERO,
    );
    for _ in 0..50 {
        body.step(&ball, &hf, &params, 0.02);
    }
    let v = body.velocity(&ball);
    println!("ball on 30 degrees after 1 s: velocity {v:?}");
    assert!(!body.at_rest);
    assert!(v.x < -1.0, "rolls downhill (-x): {v:?}");
    assert!(body.penetration(&ball, &hf) < 0.05);
}

#[test]
fn a_patch_is_asked_for_early_enough_to_take_a_high_drop_before_it_lands() {
    // Settling under the default calibration's drag lasts at least 60 frames (1.2 s): with
    // the contact predicted only `lookahead_s` (0.5 s) ahead, a cube dropped from 10 m asked
    // at 0.93 s and its patch was ready at about 2.2 s, long after it landed on the
    // heightfield.
    let cube = cube_obj(0.8);
    let text = format!(
        r#"{FLAT}
{POOL_OF_ONE}[[object]]
mesh = "{}"
position = [10.0, 13.4, 10.0]
density_kg_m3 = 900.0
"#,
        cube.display()
    );
    let sc = scene(&text);
    let opts = WorldOptions {
        manager: Some({
            let mut cfg = fast_settings(&sc);
            cfg.pool.grid_height_m = 12.0;
            cfg
        }),
        ..Default::default()
    };
    let mut world = World::from_scene(&sc, vec![CpuBackend::new()], opts).unwrap();
    // Lowest point 10 m above the ground.
    let contact_s = (2.0 * 10.0 / 9.80665f64).sqrt();
    let ready = world.manager().ready_estimate_s();
    println!("ready estimate {ready:.2} s, contact at {contact_s:.2} s");
    assert!(
        ready >= 60.0 * 0.02 && ready + 0.5 > contact_s,
        "estimate {ready} s"
    );
    let mut events = Vec::new();
    let eye = Vec3::new(10.0, 20.0, -10.0);
    while world.time_s() < contact_s + 0.3 {
        events.extend(world.step(eye).events);
    }
    let requested = kinds(&events, "object_patch_requested");
    let entered = kinds(&events, "object_entered_patch");
    println!(
        "requested at {:?} s, entered at {:?} s",
        requested.first().map(|e| e.time_s),
        entered.first().map(|e| e.time_s)
    );
    assert!(
        requested.first().is_some_and(|e| e.time_s < 0.1),
        "asked at spawn: {events:?}"
    );
    let entered_at = entered
        .first()
        .map(|e| e.time_s)
        .expect("entered its patch");
    assert!(
        entered_at < contact_s,
        "entered at {entered_at} s, after the cube reached the ground at {contact_s} s"
    );
    assert!(
        kinds(&events, "object_at_rest").is_empty()
            && kinds(&events, "object_on_heightfield").is_empty(),
        "{events:?}"
    );
    // The measured time of this patch is what the next request plans with.
    assert!(world.manager().ready_estimate_s() >= ready);
}

#[test]
fn the_prediction_asks_for_a_patch_before_the_contact_and_a_full_pool_leaves_the_object_on_the_heightfield()
 {
    let cube = cube_obj(0.8);
    // Pool of one, taken by a patch placed by hand far from where the second object lands.
    let text = format!(
        r#"{FLAT}
{POOL_OF_ONE}[[patch]]
center = [4.0, 4.0]
size_m = 5.0
[[object]]
mesh = "{}"
position = [15.0, 6.0, 15.0]
density_kg_m3 = 900.0
"#,
        cube.display()
    );
    let sc = scene(&text);
    let opts = WorldOptions {
        manager: Some(fast_settings(&sc)),
        ..Default::default()
    };
    let mut world = World::from_scene(&sc, vec![CpuBackend::new()], opts).unwrap();
    assert_eq!(world.meshes().len(), 1);
    let eye = Vec3::new(10.0, 20.0, -10.0);
    let mut events = Vec::new();
    // Lowest point 2.6 m above the ground: contact at sqrt(2 * 2.6 / g) = 0.73 s.
    let contact_s = (2.0 * f64::from(6.0 - 0.4 - SURFACE) / 9.80665).sqrt();
    let mut first_touch = None;
    for _ in 0..150 {
        let f = world.step(eye);
        events.extend(f.events);
        let o = world.objects()[0];
        if first_touch.is_none()
            && o.transform.transform_point3(Vec3::new(0.0, -0.4, 0.0)).y <= SURFACE + 1e-3
        {
            first_touch = Some(world.time_s());
        }
    }
    let touch = first_touch.expect("the cube reaches the ground");
    println!("contact at {touch:.2} s (ballistic {contact_s:.3} s)");
    assert!((touch - contact_s).abs() < 0.05);
    let predicted = kinds(&events, "object_contact_predicted");
    assert!(!predicted.is_empty());
    let first = &predicted[0];
    println!(
        "first prediction at {:.2} s: in {} s at {}",
        first.time_s,
        field(first, "in_s"),
        field(first, "contact_m")
    );
    assert!(
        first.time_s < touch - 0.3,
        "predicted at {} s",
        first.time_s
    );
    let at = field(first, "contact_m").as_array().unwrap();
    assert!((at[0].as_f64().unwrap() - 15.0).abs() < 0.5);
    assert!((at[2].as_f64().unwrap() - 15.0).abs() < 0.5);
    // The pool is taken: refused with an event saying so, the object stays on the heightfield.
    let refused = kinds(&events, "object_on_heightfield");
    assert!(!refused.is_empty(), "events: {events:?}");
    assert_eq!(field(&refused[0], "reason"), "pool_exhausted");
    assert!(refused[0].time_s < touch);
    assert!(
        events
            .iter()
            .any(|e| e.kind == "patch_refused" && field(e, "reason") == "pool_exhausted"),
        "the manager's refusal is in the events too"
    );
    // Retried while moving, not every frame.
    assert!(refused.len() <= 3, "{} refusals", refused.len());
    let o = world.objects()[0];
    assert!(o.at_rest, "rests on the heightfield");
    assert_eq!(o.on_patch, None);
    let centre = world.object_positions()[0];
    let sunk = SURFACE + 0.4 - centre.y;
    println!("resting centre {sunk:.4} m below half a side above the ground");
    assert!(sunk.abs() < 0.01, "sunk {sunk} m");
    assert!((centre.x - 15.0).abs() < 0.05 && (centre.z - 15.0).abs() < 0.05);
    // The hand-placed patch holds the pool.
    let p = world.manager().patches();
    assert_eq!(p.len(), 1);
    assert_eq!(p[0].spec.center_m, [4.0, 4.0]);
    assert_ne!(p[0].state, PatchState::Staging);
}

#[test]
fn the_particle_scale_follows_the_camera_distance_and_shrink_coarsens_it() {
    let cube = cube_obj(0.8);
    let text = format!(
        r#"{FLAT}
[manager]
pool_size = 2
patch_size_m = 5.0
patch_depth_m = 0.75
scale_bands = [[0.0, 0.2], [30.0, 0.4], [80.0, 0.8]]
[[object]]
mesh = "{}"
position = [6.0, 4.5, 6.0]
"#,
        cube.display()
    );
    let sc = scene(&text);
    let world = World::from_scene(
        &sc,
        vec![CpuBackend::new(), CpuBackend::new()],
        WorldOptions::default(),
    )
    .unwrap();
    let p = Vec3::new(6.0, 3.0, 6.0);
    let at = |d: f32| world.scale_for(p + Vec3::new(0.0, d, 0.0), p);
    assert_eq!(at(5.0), 0.2);
    assert_eq!(at(29.9), 0.2);
    assert_eq!(at(30.0), 0.4);
    assert_eq!(at(79.0), 0.4);
    assert_eq!(at(200.0), 0.8);
    // The pool is sized for the finest band.
    assert_eq!(world.manager().settings().pool.particle_scale_m, 0.2);

    // shrink = 1/8 doubles every scale: an eighth of the particles.
    let small = World::from_scene(
        &sc,
        vec![CpuBackend::new(), CpuBackend::new()],
        WorldOptions {
            shrink: 0.125,
            ..Default::default()
        },
    )
    .unwrap();
    let s = small.scale_for(p + Vec3::new(0.0, 5.0, 0.0), p);
    assert!((s - 0.4).abs() < 1e-5, "{s}");
    // On a patch big and deep enough for the frozen ring and the rounding not to dominate,
    // the pool's granule capacity falls with shrink.
    let big = scene(
        "[manager]\npool_size = 1\npatch_size_m = 16.0\npatch_depth_m = 4.0\n\
         scale_bands = [[0.0, 0.2]]\n",
    );
    let cap = |shrink: f32| {
        let w = World::from_scene(
            &big,
            vec![CpuBackend::new()],
            WorldOptions {
                shrink,
                ..Default::default()
            },
        )
        .unwrap();
        w.manager().capacity().0
    };
    let (full, eighth) = (cap(1.0), cap(0.125));
    let ratio = eighth as f64 / full as f64;
    println!("granule capacity {full} -> {eighth} at shrink 1/8 ({ratio:.3})");
    assert!(ratio > 0.1 && ratio < 0.18, "ratio {ratio}");

    // A triggered patch takes the scale of its distance: a camera 40 m away gives 0.4.
    let mut world = World::from_scene(
        &sc,
        vec![CpuBackend::new(), CpuBackend::new()],
        WorldOptions {
            manager: Some(fast_settings(&sc)),
            ..Default::default()
        },
    )
    .unwrap();
    let eye = Vec3::new(6.0, 43.0, 6.0);
    let mut scale = None;
    for _ in 0..10 {
        world.step(eye);
        if let Some(p) = world.manager().patches().first() {
            scale = Some(p.spec.particle_scale_m);
            break;
        }
    }
    assert_eq!(scale, Some(0.4));
}

#[test]
fn bad_world_options_are_errors_naming_the_option() {
    let sc = scene(FLAT);
    for (shrink, ok) in [
        (0.0, false),
        (-0.5, false),
        (1.5, false),
        (f32::NAN, false),
        (1.0, true),
        (0.01, true),
    ] {
        let r = World::from_scene(
            &sc,
            (0..10).map(|_| CpuBackend::new()).collect(),
            WorldOptions {
                shrink,
                ..Default::default()
            },
        );
        match (r, ok) {
            (Ok(_), true) => {}
            (Err(WorldError::InvalidOption { field, .. }), false) => assert_eq!(field, "shrink"),
            (r, _) => panic!("shrink {shrink}: {r:?}"),
        }
    }
    // A shrink so strong that the scale outgrows the patch.
    let r = World::from_scene(
        &sc,
        (0..10).map(|_| CpuBackend::new()).collect(),
        WorldOptions {
            shrink: 1e-6,
            ..Default::default()
        },
    );
    assert!(
        matches!(
            &r,
            Err(WorldError::InvalidOption {
                field: "shrink",
                ..
            })
        ),
        "{r:?}"
    );
    let r = World::from_scene(&sc, vec![CpuBackend::new()], WorldOptions::default());
    let msg = r.unwrap_err().to_string();
    assert!(msg.contains("pool_size"), "{msg}");
    // A missing mesh is named with its object.
    let d = dir();
    let gone = d.join("gone.obj");
    std::fs::write(&gone, "v 0 0 0\n").unwrap();
    let sc = scene(&format!(
        "{FLAT}\n[[object]]\nmesh = \"{}\"\n",
        gone.display()
    ));
    let msg = World::from_scene(
        &sc,
        (0..10).map(|_| CpuBackend::new()).collect(),
        WorldOptions::default(),
    )
    .unwrap_err()
    .to_string();
    assert!(msg.contains("object[0].mesh"), "{msg}");
}

#[test]
fn an_object_whose_mesh_is_not_closed_is_refused_before_the_first_frame() {
    // A cube with its top face's two triangles taken out: four open edges.
    let mut open = cuboid([0.5; 3]);
    let top: Vec<usize> = (0..open.triangles.len())
        .filter(|&t| {
            open.triangles[t]
                .iter()
                .all(|&v| open.positions[v as usize][1] > 0.2)
        })
        .collect();
    assert_eq!(top.len(), 2, "the cube's top is two triangles");
    for &t in top.iter().rev() {
        open.triangles.remove(t);
    }
    let path = dir().join("open-cube.obj");
    open.write_obj(&path, "cube without its top").unwrap();
    let pool = || (0..1).map(|_| CpuBackend::new()).collect::<Vec<_>>();
    let text = |mesh: &Path| {
        format!(
            "{FLAT}\n{POOL_OF_ONE}[[object]]\nmesh = \"{}\"\nposition = [10.0, 5.0, 10.0]\n",
            mesh.display()
        )
    };
    let Err(e) = World::from_scene(&scene(&text(&path)), pool(), WorldOptions::default()) else {
        panic!("an open mesh is refused");
    };
    let msg = e.to_string();
    assert!(!msg.contains('\n'), "one line: {msg}");
    assert!(
        msg.contains("object[0].mesh") && msg.contains("not closed: 4 edges"),
        "{msg}"
    );
    // The same cube whole is accepted.
    World::from_scene(
        &scene(&text(&cube_obj(0.5))),
        pool(),
        WorldOptions::default(),
    )
    .expect("a closed cube is accepted");
}

#[test]
fn a_pool_larger_than_the_machine_is_refused_before_the_first_frame() {
    // 5 m patches of 1 mm particles: billions of particles a simulation.
    let fine = POOL_OF_ONE.replace("particle_scale_m = 0.25", "particle_scale_m = 0.001");
    let sc = scene(&format!("{FLAT}\n{fine}"));
    let Err(e) = World::from_scene(&sc, vec![CpuBackend::new()], WorldOptions::default()) else {
        panic!("a pool beyond the machine's memory is refused");
    };
    let msg = e.to_string();
    assert!(!msg.contains('\n'), "one line: {msg}");
    assert!(
        msg.starts_with("manager.particle_scale_m: at a particle scale of 0.001 m")
            && msg.contains("more than this machine's"),
        "{msg}"
    );
    // A hand-placed patch finer than the manager's scale is the field named.
    let sc = scene(&format!(
        "{FLAT}\n{POOL_OF_ONE}[[patch]]\ncenter = [10.0, 10.0]\nsize_m = 4.0\nparticle_scale_m = 0.001\n"
    ));
    let Err(e) = World::from_scene(&sc, vec![CpuBackend::new()], WorldOptions::default()) else {
        panic!("refused");
    };
    let msg = e.to_string();
    assert!(msg.starts_with("patch[0].particle_scale_m: "), "{msg}");
    // The usual scale is accepted.
    let sc = scene(&format!("{FLAT}\n{POOL_OF_ONE}"));
    World::from_scene(&sc, vec![CpuBackend::new()], WorldOptions::default())
        .expect("a 0.25 m pool fits");
}

#[test]
fn an_object_spawns_with_its_rotation_about_its_mesh_origin() {
    // A 0.4 x 2 x 0.4 m post whose mesh origin is at its foot, laid along +z by 90 degrees
    // about x and turned 30 degrees about y: its foot stays at the spawn position and its
    // top points along (sin 30, 0, cos 30).
    let mut post = cuboid([0.4, 2.0, 0.4]);
    for p in &mut post.positions {
        p[1] += 1.0;
    }
    let path = dir().join("post.obj");
    post.write_obj(&path, "test post").unwrap();
    let text = format!(
        r#"{FLAT}
{POOL_OF_ONE}[[object]]
mesh = "{}"
position = [10.0, 8.0, 10.0]
rotation_deg = [90.0, 30.0, 0.0]
"#,
        path.display()
    );
    let sc = scene(&text);
    assert_eq!(sc.objects[0].rotation_deg, [90.0, 30.0, 0.0]);
    assert_eq!(sc.object_spawns()[0].rotation_deg, [90.0, 30.0, 0.0]);
    let opts = WorldOptions {
        manager: Some(fast_settings(&sc)),
        ..Default::default()
    };
    let mut world = World::from_scene(&sc, vec![CpuBackend::new()], opts).unwrap();
    world.step(Vec3::new(10.0, 20.0, -10.0));
    let t = world.objects()[0].transform;
    let foot = t.transform_point3(Vec3::ZERO);
    let top = t.transform_point3(Vec3::new(0.0, 2.0, 0.0));
    let axis = (top - foot) / 2.0;
    let want = Vec3::new(30f32.to_radians().sin(), 0.0, 30f32.to_radians().cos());
    println!("foot {foot}, axis {axis}");
    // One 20 ms frame of free fall from rest moves it 2 mm down.
    assert!(
        (foot - Vec3::new(10.0, 8.0, 10.0)).length() < 0.01,
        "foot at {foot}"
    );
    assert!((axis - want).length() < 1e-4, "axis {axis}, want {want}");
}

#[test]
fn a_coarse_copy_of_a_shape_keeps_its_mass_and_a_spread_of_its_points() {
    let mesh = uv_sphere(0.5, 48, 24);
    let shape = shape_of(&mesh, 700.0);
    assert!(shape.points.len() > 500, "{} points", shape.points.len());
    let coarse = shape.with_at_most(128);
    let n = coarse.points.len();
    assert!((64..=128).contains(&n), "{n} points");
    assert!(coarse.points.iter().all(|p| shape.points.contains(p)));
    assert_eq!(
        (coarse.mass_kg, coarse.inertia_kg_m2, coarse.radius_m),
        (shape.mass_kg, shape.inertia_kg_m2, shape.radius_m)
    );
    // Spread over the sphere: points below and above its centre, on either side.
    for axis in [Vec3::X, Vec3::Y, Vec3::Z] {
        let d: Vec<f32> = coarse.points.iter().map(|p| p.dot(axis)).collect();
        let (lo, hi) = d
            .iter()
            .fold((0.0f32, 0.0f32), |(a, b), &v| (a.min(v), b.max(v)));
        assert!(lo < -0.4 && hi > 0.4, "{axis}: {lo}..{hi}");
    }
    assert_eq!(shape.with_at_most(10_000).points, shape.points);
}

#[test]
fn a_wall_time_step_budget_applies_to_paced_worlds_only() {
    // The scene's step budget in milliseconds paces a frame loop tied to a display; an
    // unpaced (lock-step) world steps every patch every frame, deterministic. The
    // deterministic budget and the lag apply to both.
    let text = format!(
        "{FLAT}{POOL_OF_ONE}step_budget_ms = 12.0\nstep_budget_particle_substeps = 5000\n\
         step_max_lag_frames = 3\n"
    );
    let sc = scene(&text);
    let budget = |realtime: bool| {
        let opts = WorldOptions {
            realtime,
            ..WorldOptions::default()
        };
        let w = World::from_scene(&sc, vec![CpuBackend::new()], opts).unwrap();
        w.manager().settings().step.budget
    };
    let paced = budget(true);
    assert_eq!(paced.ms, Some(12.0));
    assert_eq!(paced.particle_substeps, Some(5000));
    assert_eq!(paced.max_lag_frames, 3);
    let unpaced = budget(false);
    assert_eq!(unpaced.ms, None);
    assert_eq!(unpaced.particle_substeps, Some(5000));
    assert_eq!(unpaced.max_lag_frames, 3);
}
