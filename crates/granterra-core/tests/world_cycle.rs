//! The whole cycle end to end on the CPU backend: an object falls, its predicted contact
//! leases a patch, the patch settles and fades in, the object enters as its particle shell,
//! hits the sand and comes to rest, the patch reverts, and the final heightfield keeps the
//! object's dent with the sand's volume kept (within 5%; measured +3.9%); and memory stays
//! flat over cycles.
//!
//! Small and coarse so it runs in seconds: a 5 m patch, 1 m deep, quarter-metre particles.

use std::path::{Path, PathBuf};

use glam::Vec3;
use granterra_core::convert::calibration::Calibration;
use granterra_core::granular::{CpuBackend, GranularBackend as _};
use granterra_core::mesh::cuboid;
use granterra_core::metrics::Event;
use granterra_core::scene::Scene;
use granterra_core::world::*;

const SURFACE: f32 = 3.0;
const EYE: Vec3 = Vec3::new(10.0, 15.0, -5.0);

fn dir() -> PathBuf {
    let d = std::env::temp_dir().join(format!("granterra-world-cycle-{}", std::process::id()));
    std::fs::create_dir_all(&d).unwrap();
    d
}

fn scene(name: &str, objects: &str) -> Scene {
    let cube = dir().join(format!("cube-{name}.obj"));
    cuboid([1.0; 3]).write_obj(&cube, "test cube").unwrap();
    let text = format!(
        r#"
[terrain.generate]
kind = "flat"
size = [80, 80]
cell_size_m = 0.25
base_m = 3.0
[manager]
pool_size = 1
patch_size_m = 5.0
patch_depth_m = 1.0
lookahead_s = 1.5
particle_scale_m = 0.25
revert_after_s = 1.0
fade_in_s = 0.2
{}"#,
        objects.replace("CUBE", &cube.display().to_string())
    );
    Scene::parse(&text, Path::new("world-cycle.toml"), &dir()).unwrap()
}

fn options(sc: &Scene) -> WorldOptions {
    WorldOptions {
        manager: Some({
            let mut cfg = sc.manager.settings.clone();
            // Objects here meet their patch within half a second of asking for it, sooner
            // than the default calibration's settling drag lets a bed show (60 frames): these
            // tests of the objects' path settle without the drag, 10 frames.
            cfg.conversion.calibration = Some(Calibration::undamped());
            cfg.conversion.settle_frames = 10;
            cfg.revert.resolution = [160, 160];
            cfg.pool.grid_height_m = 4.0;
            cfg.step.rest_speed = Some(0.1);
            cfg.step.rest_time_s = Some(0.2);
            cfg
        }),
        ..Default::default()
    }
}

fn kinds<'a>(events: &'a [Event], kind: &str) -> Vec<&'a Event> {
    events.iter().filter(|e| e.kind == kind).collect()
}

fn str_field<'a>(e: &'a Event, key: &str) -> &'a str {
    e.fields.get(key).and_then(|v| v.as_str()).unwrap_or("")
}

#[test]
fn an_object_falls_enters_its_patch_rests_and_the_reverted_terrain_keeps_its_dent() {
    let sc = scene(
        "dent",
        r#"
[[object]]
mesh = "CUBE"
position = [10.0, 5.0, 10.0]
density_kg_m3 = 3000.0
"#,
    );
    let mut world = World::from_scene(&sc, vec![CpuBackend::new()], options(&sc)).unwrap();
    let hf0 = world.heightfield().clone();
    let mut events: Vec<Event> = Vec::new();
    let mut frames = Vec::new();
    let mut drawn_with_object = 0;
    while world.time_s() < 40.0 {
        let f = world.step(EYE);
        let left = f.events.iter().any(|e| e.kind == "object_left_patch");
        events.extend(f.events.iter().cloned());
        if world.objects()[0].on_patch.is_some() && drawn_with_object == 0 {
            let views = world.patch_views();
            assert_eq!(views.len(), 1);
            let v = &views[0];
            assert_eq!(v.positions.len(), v.body_ids.len());
            assert!(
                v.object_particles > 20,
                "{} object particles",
                v.object_particles
            );
            let last = *v.body_ids.last().unwrap();
            assert!(
                v.body_ids[v.positions.len() - v.object_particles..]
                    .iter()
                    .all(|b| *b == last)
            );
            drawn_with_object = v.object_particles;
        }
        frames.push(f);
        if left {
            break;
        }
    }
    let t_end = world.time_s();
    let seq: Vec<String> = events
        .iter()
        .filter(|e| e.kind != "object_contact_predicted")
        .map(|e| {
            if e.kind == "patch_transition" {
                format!(
                    "{:.2} {}->{}",
                    e.time_s,
                    str_field(e, "from"),
                    str_field(e, "to")
                )
            } else {
                format!("{:.2} {}", e.time_s, e.kind)
            }
        })
        .collect();
    println!("events: {seq:#?}");
    let at = |kind: &str| {
        kinds(&events, kind)
            .first()
            .map(|e| e.time_s)
            .unwrap_or_else(|| panic!("no {kind} in {seq:?}"))
    };
    let transition = |to: &str| {
        events
            .iter()
            .find(|e| e.kind == "patch_transition" && str_field(e, "to") == to)
            .map(|e| e.time_s)
            .unwrap_or_else(|| panic!("no transition to {to} in {seq:?}"))
    };
    let requested = at("object_patch_requested");
    let entered = at("object_entered_patch");
    let left = at("object_left_patch");
    let faded = transition("fading_in");
    let rest = transition("at_rest");
    let reverting = transition("reverting");
    // Bottom 1.5 m above ground: contact after 0.55 s, predicted 1.5 s ahead.
    assert!(requested < 0.1, "requested at {requested}");
    assert!(entered < 0.55, "entered at {entered}, after the impact");
    assert!(
        faded <= entered,
        "entered at {entered} before the fade at {faded}"
    );
    assert!(entered < rest && rest < reverting && reverting < left);
    assert!(left < t_end + 1e-9);
    assert!(drawn_with_object > 0);
    let entered_ev = kinds(&events, "object_entered_patch")[0];
    println!("entered: {:?}", entered_ev.fields);
    // It enters falling, above the bed: it is not moved down onto it (a jump of up to a
    // particle), it falls there itself.
    let lift = entered_ev.fields["lift_m"].as_f64().unwrap();
    assert!(lift >= 0.0, "a falling object moved {lift} m at its entry");
    // The timers are filled in.
    assert!(frames.iter().any(|f| f.convert_ms > 0.0));
    assert!(frames.iter().any(|f| f.upload_bytes > 0));
    assert!(
        frames
            .iter()
            .all(|f| f.objects_ms >= 0.0 && f.manager_ms >= 0.0)
    );
    assert!(frames.iter().any(|f| f.particles_active > 0));

    // The dent: the terrain under the object is well below the old surface.
    let o = world.objects()[0];
    assert_eq!(o.on_patch, None);
    let centre = world.object_positions()[0];
    let hf = world.heightfield();
    let under = hf.sample_bilinear(centre.x, centre.z);
    // The depression under the object: the lowest sample within its footprint.
    let lowest = (0..80)
        .flat_map(|z| (0..80).map(move |x| (x, z)))
        .filter(|&(x, z)| {
            let [wx, wz] = hf.sample_to_world(x, z);
            (wx - centre.x).hypot(wz - centre.z) <= 0.6
        })
        .map(|(x, z)| hf.get(x, z))
        .fold(f32::INFINITY, f32::min);
    let dent = SURFACE - lowest;
    // The sand's volume over the lease, against the patch's sand (5 m x 5 m x 1 m).
    let info_rect = hf.full_rect();
    let v0 = hf0.region_volume(info_rect, 0.0).unwrap();
    let v1 = hf.region_volume(info_rect, 0.0).unwrap();
    let rel = (v1 - v0) / (5.0 * 5.0 * 1.0);
    println!(
        "after {t_end:.2} s: object centre {centre:?}, terrain under its centre {under:.3} m, lowest under it {lowest:.3} m (dent {dent:.3} m), sand volume change {:+.4} m^3 ({:+.2}% of the patch's sand)",
        v1 - v0,
        100.0 * rel
    );
    assert!(dent > 0.03, "dent {dent} m");
    // The same round trip without the object changes the volume too (measured +4.4%: the
    // conversions at a heightfield cell equal to the particle diameter; +0.2% at twice it);
    // against it, the object's impact moves sand without making or losing it.
    let control = round_trip_without_object();
    println!(
        "volume change with the object {:+.2}%, without {:+.2}%: the object's own {:+.2}%",
        100.0 * rel,
        100.0 * control,
        100.0 * (rel - control)
    );
    assert!(control.abs() < 0.05, "round trip {:.2}%", 100.0 * control);
    assert!(
        (rel - control).abs() < 0.02,
        "the object changed the volume by {:.2}%",
        100.0 * (rel - control)
    );
    // Around the object, the sand it pushed aside stands higher somewhere.
    let rim = hf
        .data()
        .iter()
        .map(|h| h - SURFACE)
        .fold(f32::NEG_INFINITY, f32::max);
    println!("highest rim {rim:.3} m");

    // After leaving, the object settles on the new heightfield as a rigid body, over its
    // dent, and asks for no new patch.
    for _ in 0..150 {
        world.step(EYE);
    }
    let o = world.objects()[0];
    assert!(o.at_rest, "at rest on the new heightfield");
    assert_eq!(o.on_patch, None);
    let after = world.object_positions()[0];
    let t = o.transform;
    let low = world.meshes()[o.mesh]
        .positions
        .iter()
        .map(|p| t.transform_point3(Vec3::from(*p)).y)
        .fold(f32::INFINITY, f32::min);
    let sink = world.heightfield().sample_bilinear(after.x, after.z);
    println!(
        "settled out of the patch: centre {after:?} (left at {centre:?}), lowest corner {low:.3} m, terrain under its centre {sink:.3} m"
    );
    assert!(after.y <= centre.y + 1e-3, "it settled down, not up");
    assert!(
        (after.x - centre.x).hypot(after.z - centre.z) < 0.3,
        "it stayed over its dent"
    );
    assert!(
        world.manager().patches().is_empty(),
        "no new patch for a resting object"
    );
}

#[test]
fn memory_stays_flat_over_cycles_of_repeated_objects() {
    let sc = scene(
        "memory",
        r#"
[[object]]
mesh = "CUBE"
position = [10.0, 4.5, 5.0]
density_kg_m3 = 1500.0
repeat_every_s = 6.0
repeat_count = 3
repeat_step_m = [0.0, 0.0, 5.0]
"#,
    );
    let mut world = World::from_scene(&sc, vec![CpuBackend::new()], options(&sc)).unwrap();
    let mut seen = Vec::new();
    let mut log = Vec::new();
    let mut left = 0;
    let mut last_patch = None;
    while world.time_s() < 30.0 && left < 3 {
        let f = world.step(EYE);
        log.extend(
            f.events
                .iter()
                .filter(|e| e.kind != "object_contact_predicted")
                .map(|e| {
                    format!(
                        "{:.2} {} {}",
                        e.time_s,
                        e.kind,
                        serde_json::to_string(&e.fields).unwrap_or_default()
                    )
                }),
        );
        left += f
            .events
            .iter()
            .filter(|e| e.kind == "object_left_patch")
            .count();
        if let Some(p) = world.manager().patches().first() {
            if last_patch != Some(p.id) && p.particles > 0 {
                last_patch = Some(p.id);
                let be = &world.manager().pool()[0];
                let sim = be.sim().unwrap();
                seen.push((
                    be.stats().bytes,
                    sim.state().particles.position.capacity(),
                    sim.state().bodies.position.capacity(),
                ));
            }
        }
    }
    println!("{left} cycles by {:.2} s: {seen:?}", world.time_s());
    assert_eq!(left, 3, "three objects in and out: {log:#?}");
    assert_eq!(seen.len(), 3);
    assert!(
        seen.iter().all(|s| *s == seen[0]),
        "capacities changed: {seen:?}"
    );
    assert_eq!(world.manager().free_slots(), 1);
    assert_eq!(world.objects().len(), 3);
}

/// The control of the dent test: the same terrain and patch, placed by hand, no object;
/// returns the change of the sand's volume as a fraction of the patch's sand.
fn round_trip_without_object() -> f64 {
    let mut sc = scene(
        "control",
        "[[patch]]\ncenter = [10.0, 10.0]\nsize_m = 5.0\n",
    );
    sc.objects.clear();
    let mut world = World::from_scene(&sc, vec![CpuBackend::new()], options(&sc)).unwrap();
    let hf0 = world.heightfield().clone();
    let mut reverted = false;
    while world.time_s() < 20.0 && !reverted {
        let f = world.step(EYE);
        reverted = !f.report.reverted.is_empty();
    }
    assert!(reverted, "the control patch reverted");
    let hf = world.heightfield();
    let v0 = hf0.region_volume(hf0.full_rect(), 0.0).unwrap();
    let v1 = hf.region_volume(hf.full_rect(), 0.0).unwrap();
    let rel = (v1 - v0) / (5.0 * 5.0 * 1.0);
    let worst = hf
        .data()
        .iter()
        .map(|h| (h - SURFACE).abs())
        .fold(0.0f32, f32::max);
    println!(
        "control, no object, reverted by {:.2} s: sand volume {:+.4} m^3 ({:+.2}% of the patch's sand), largest height change {worst:.3} m",
        world.time_s(),
        v1 - v0,
        100.0 * rel
    );
    rel
}

/// A scene's patches convert with the packing constants measured in its material's model,
/// unless the settings give their own.
#[test]
fn patches_convert_with_the_packing_of_the_scenes_model() {
    let calibration = |material: &str, given: bool| {
        let sc = scene("packing", material);
        let opts = WorldOptions {
            manager: if given { options(&sc).manager } else { None },
            ..options(&sc)
        };
        let world = World::from_scene(&sc, vec![CpuBackend::new()], opts).unwrap();
        world.manager().settings().resolved_calibration()
    };
    let pbd = "[material]\nmodel = \"pbd\"\n";
    assert_eq!(calibration("", false), Calibration::damped());
    assert_eq!(calibration(pbd, false), Calibration::position_based());
    assert_eq!(calibration(pbd, true), Calibration::undamped());
}
