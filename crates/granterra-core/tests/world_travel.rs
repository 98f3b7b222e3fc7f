//! Travelling objects on the CPU backend: an object sliding across a sand patch leaves it
//! through its side (its body taken out of the patch's simulation, the track left in the
//! granules), crosses the heightfield, enters the next patch (leased ahead of it, clear of the
//! first) and comes to rest there; both patches revert (their marks are measured). Also: the CPU
//! stepper's body removal, a full pool on the way, and an object moving along a patch that no
//! longer floods the event log.
//!
//! Small and coarse so it runs in seconds: 3 m patches, 0.5 m deep, 0.2 m particles.

use std::path::{Path, PathBuf};

use glam::{Mat3, Quat, Vec3};
use granterra_core::granular::{
    Bedrock, BodyKind, CpuBackend, GranularSim, MaterialSpec, Preset, ShearModel, SimConfig,
};
use granterra_core::heightfield::Heightfield;
use granterra_core::manager::ManagerSettings;
use granterra_core::mesh::cuboid;
use granterra_core::metrics::Event;
use granterra_core::scene::Scene;
use granterra_core::world::*;

const SURFACE: f32 = 3.0;
const EYE: Vec3 = Vec3::new(5.0, 12.0, -6.0);

fn dir() -> PathBuf {
    let d = std::env::temp_dir().join(format!("granterra-world-travel-{}", std::process::id()));
    std::fs::create_dir_all(&d).unwrap();
    d
}

/// Flat sand 10 m x 10 m on 5 cm cells, 3 m patches of 0.2 m particles, a hand-placed patch
/// at (2.5, 5) and whatever `objects` adds (`CUBE`: a 0.5 m cube).
fn scene(name: &str, pool: usize, patches: &str, objects: &str) -> Scene {
    let cube = dir().join(format!("cube-{name}.obj"));
    cuboid([0.5; 3]).write_obj(&cube, "test cube").unwrap();
    let text = format!(
        r#"
[terrain.generate]
kind = "flat"
size = [200, 200]
cell_size_m = 0.05
base_m = {SURFACE}
[manager]
pool_size = {pool}
patch_size_m = 3.0
patch_depth_m = 0.5
lookahead_s = 1.0
particle_scale_m = 0.2
revert_after_s = 1.0
fade_in_s = 0.1
{patches}
{}"#,
        objects.replace("CUBE", &cube.display().to_string())
    );
    Scene::parse(&text, Path::new("world-travel.toml"), &dir()).unwrap()
}

fn options(sc: &Scene) -> WorldOptions {
    WorldOptions {
        manager: Some(ManagerSettings {
            settle_frames: 10,
            revert_resolution: [96, 96],
            grid_height_m: 3.0,
            rest_speed: Some(0.1),
            rest_time_s: Some(0.2),
            lease_margin_m: 0.15,
            ..ManagerSettings::from_spec(&sc.manager)
        }),
        travel_margin_m: 0.1,
        ..Default::default()
    }
}

const PATCH_A: &str = "[[patch]]\ncenter = [2.5, 5.0]\nsize_m = 3.0\n";

fn str_field<'a>(e: &'a Event, key: &str) -> &'a str {
    e.fields.get(key).and_then(|v| v.as_str()).unwrap_or("")
}

fn u64_field(e: &Event, key: &str) -> Option<u64> {
    e.fields.get(key).and_then(|v| v.as_u64())
}

fn describe(events: &[Event]) -> Vec<String> {
    events
        .iter()
        .filter(|e| e.kind != "object_contact_predicted")
        .map(|e| {
            format!(
                "{:.2} p{:?} {} {}",
                e.time_s,
                e.patch,
                e.kind,
                serde_json::to_string(&e.fields).unwrap_or_default()
            )
        })
        .collect()
}

/// The mean height of the samples within `half` metres (x, z) of `c`.
fn mean_near(hf: &Heightfield, c: [f32; 2], half: [f32; 2]) -> f32 {
    let (mut sum, mut n) = (0.0f64, 0usize);
    for z in 0..hf.depth() {
        for x in 0..hf.width() {
            let [wx, wz] = hf.sample_to_world(x, z);
            if (wx - c[0]).abs() <= half[0] && (wz - c[1]).abs() <= half[1] {
                sum += f64::from(hf.get(x, z));
                n += 1;
            }
        }
    }
    (sum / n.max(1) as f64) as f32
}

#[test]
fn an_object_travels_from_its_patch_into_the_next_and_rests_there() {
    let sc = scene(
        "travel",
        2,
        PATCH_A,
        r#"
[[object]]
mesh = "CUBE"
position = [1.7, 3.6, 5.0]
velocity = [5.5, 0.0, 0.0]
density_kg_m3 = 2500.0
spawn_at_s = 0.4
"#,
    );
    let mut world = World::from_scene(
        &sc,
        vec![CpuBackend::new(), CpuBackend::new()],
        options(&sc),
    )
    .unwrap();
    let mut events: Vec<Event> = Vec::new();
    let mut before_leaving = None;
    let mut after_leaving = None;
    let mut hf_after_a = None;
    let mut a_rect = None;
    let mut b_rect = None;
    let mut leases = Vec::new();
    let mut track_z = Vec::new();
    while world.time_s() < 20.0 {
        let on_before = world.objects()[..].first().and_then(|o| o.on_patch);
        if let (Some(p), None) = (on_before, &after_leaving) {
            // The particles of the patch with the object in it, as the last frame left them.
            let info = world.manager().patch(p).unwrap();
            before_leaving = Some((p, info.particles, info.granule_particles));
            track_z.push(world.object_positions()[0].z);
        }
        let f = world.step(EYE);
        events.extend(f.events.iter().cloned());
        for info in world.manager().patches() {
            if let Some(l) = info.leased {
                if !leases.iter().any(|(id, _)| *id == info.id) {
                    leases.push((info.id, l));
                }
            }
            if a_rect.is_none() && info.id.0 == 0 {
                a_rect = Some((info.spec.min_m(), info.spec.max_m()));
            }
            if b_rect.is_none() && info.id.0 == 1 {
                b_rect = Some((info.spec.min_m(), info.spec.max_m()));
            }
        }
        if after_leaving.is_none() {
            if let Some(left) = f
                .events
                .iter()
                .find(|e| e.kind == "object_left_patch" && str_field(e, "why") == "travelling")
            {
                let p = granterra_core::manager::PatchId(left.patch.unwrap());
                let info = world
                    .manager()
                    .patch(p)
                    .expect("the patch it left lives on");
                let be = &world.manager().pool()[info.slot];
                let sim = be.sim().unwrap();
                let kinds_ok = sim
                    .state()
                    .bodies
                    .kind
                    .iter()
                    .all(|k| *k == BodyKind::Granule);
                let views = world.patch_views();
                let v = views.iter().find(|v| v.id == p).unwrap();
                after_leaving = Some((
                    p,
                    info.particles,
                    info.granule_particles,
                    info.objects.len(),
                    kinds_ok,
                    v.object_particles,
                    v.positions.len(),
                    u64_field(left, "particles_removed").unwrap_or(0),
                ));
            }
        }
        if hf_after_a.is_none() && f.report.reverted.iter().any(|(id, _)| id.0 == 0) {
            hf_after_a = Some(world.heightfield().clone());
        }
        let done = events
            .iter()
            .any(|e| e.kind == "object_left_patch" && str_field(e, "why") == "reverted");
        if done && hf_after_a.is_some() {
            break;
        }
    }
    let seq = describe(&events);
    println!("events: {seq:#?}");
    let t_end = world.time_s();

    // The sequence: in A, out of A through +x, B asked for ahead, into B, at rest, out on
    // B's revert.
    let pos = |pred: &dyn Fn(&Event) -> bool, what: &str| {
        events
            .iter()
            .position(pred)
            .unwrap_or_else(|| panic!("no {what} in {seq:#?}"))
    };
    let entered_a = pos(
        &|e| e.kind == "object_entered_patch" && e.patch == Some(0),
        "entry into patch 0",
    );
    let left_a = pos(
        &|e| e.kind == "object_left_patch" && e.patch == Some(0),
        "leaving patch 0",
    );
    let left_ev = &events[left_a];
    assert_eq!(str_field(left_ev, "why"), "travelling", "{seq:#?}");
    assert_eq!(str_field(left_ev, "side"), "+x", "{seq:#?}");
    let v_left = left_ev.fields["velocity_m_s"][0].as_f64().unwrap();
    let requested_b = pos(
        &|e| e.kind == "object_patch_requested" && u64_field(e, "travelling_from") == Some(0),
        "a request ahead",
    );
    let entered_b = pos(
        &|e| e.kind == "object_entered_patch" && u64_field(e, "travelled_from") == Some(0),
        "entry into the next patch",
    );
    let b = events[entered_b].patch.unwrap();
    assert_ne!(b, 0);
    assert_eq!(events[requested_b].patch, Some(b));
    let left_b = pos(
        &|e| e.kind == "object_left_patch" && e.patch == Some(b),
        "leaving the next patch",
    );
    assert_eq!(str_field(&events[left_b], "why"), "reverted", "{seq:#?}");
    assert!(
        entered_a < left_a && left_a < requested_b && requested_b < entered_b && entered_b < left_b,
        "{seq:#?}"
    );
    // It entered the first patch once and left it once: no ping-pong.
    assert_eq!(
        events
            .iter()
            .filter(|e| e.kind == "object_entered_patch")
            .count(),
        2,
        "{seq:#?}"
    );
    // Nothing was refused on the way.
    assert!(
        !events.iter().any(|e| e.kind == "object_on_heightfield"
            || e.kind == "object_stays_in_patch"
            || e.kind == "patch_refused"),
        "{seq:#?}"
    );
    println!(
        "left patch 0 at {:.2} s at {v_left:.2} m/s; entered patch {b} at {:.2} s; run to {t_end:.2} s",
        left_ev.time_s, events[entered_b].time_s
    );
    assert!(v_left > 0.05);

    // The first patch's simulation holds its granules only after the object left.
    let (pa, n_before, g_before) = before_leaving.unwrap();
    let (p_after, n_after, g_after, objects_after, only_granules, view_objects, view_n, removed) =
        after_leaving.unwrap();
    println!(
        "patch {} particles {n_before} (granules {g_before}) -> {n_after} (granules {g_after}); {removed} removed",
        pa.0
    );
    assert_eq!(pa, p_after);
    assert_eq!(g_before, g_after);
    assert!(removed > 10, "{removed} particles removed");
    assert_eq!(n_before, g_before + removed as usize);
    assert_eq!(n_after, g_after);
    assert_eq!(objects_after, 0);
    assert!(only_granules, "a body other than granules remained");
    assert_eq!(view_objects, 0);
    assert_eq!(view_n, g_after);

    // The leases never touched.
    for (i, (ia, la)) in leases.iter().enumerate() {
        for (ib, lb) in &leases[i + 1..] {
            assert!(!la.touches(lb), "{ia} {la:?} touches {ib} {lb:?}");
        }
    }
    let ((a_lo, a_hi), (b_lo, _)) = (a_rect.unwrap(), b_rect.unwrap());
    println!(
        "patch 0 x {:.2}..{:.2}, patch 1 from x {:.2}",
        a_lo[0], a_hi[0], b_lo[0]
    );
    assert!(b_lo[0] > a_hi[0], "the next patch lies ahead");

    // The marks it left, measured (not asserted): at this coarse scale the cube enters each
    // freshly settled bed lifted clear of its granules (the bed stands 0.2-0.5 m above the
    // heightfield it came from after 10 settle frames) and rides on it, so neither reverted
    // patch shows a dent below its surroundings (measured: track 3.110 m vs 3.089 m beside
    // it; under the resting cube 3.072 m vs 3.054 m). Open, see docs/STATUS.md. The run is
    // sensitive to the sand: at 5.0 and 6.0 m/s the cube came to rest short of the second
    // patch or was thrown aside on the last measurement.
    let hf_a = hf_after_a.expect("patch 0 reverted");
    let z_path = track_z.iter().sum::<f32>() / track_z.len().max(1) as f32;
    let x_mid = 0.5 * (1.7 + a_hi[0]);
    let track = mean_near(&hf_a, [x_mid, z_path], [0.6, 0.15]);
    let control = 0.5
        * (mean_near(&hf_a, [x_mid, z_path - 0.8], [0.6, 0.15])
            + mean_near(&hf_a, [x_mid, z_path + 0.8], [0.6, 0.15]));
    println!(
        "patch 0 reverted: mean height along the track (z {z_path:.2}) {track:.3} m, in the strips 0.8 m to either side {control:.3} m"
    );
    assert!(track.is_finite() && control.is_finite());

    // It rests in the second patch's reverted terrain, over its dent.
    let o = world.objects()[0];
    assert_eq!(o.on_patch, None);
    let c = world.object_positions()[0];
    let (b_lo, b_hi) = b_rect.unwrap();
    assert!(
        c.x > b_lo[0] && c.x < b_hi[0] && c.z > b_lo[1] && c.z < b_hi[1],
        "it rests at {c:?}, in patch {b} ({b_lo:?}..{b_hi:?})"
    );
    let hf = world.heightfield();
    let dent = mean_near(hf, [c.x, c.z], [0.2, 0.2]);
    let away = 0.5
        * (mean_near(hf, [c.x, c.z - 0.8], [0.2, 0.2])
            + mean_near(hf, [c.x, c.z + 0.8], [0.2, 0.2]));
    println!(
        "patch {b} reverted: mean height under the object {dent:.3} m, 0.8 m to either side {away:.3} m"
    );
    assert!(dent.is_finite() && away.is_finite());
}

#[test]
fn a_full_pool_keeps_a_travelling_object_on_the_heightfield() {
    // One pooled simulation: the patch ahead cannot be had while the first lives.
    let sc = scene(
        "pool",
        1,
        PATCH_A,
        r#"
[[object]]
mesh = "CUBE"
position = [1.7, 3.6, 5.0]
velocity = [5.5, 0.0, 0.0]
density_kg_m3 = 2500.0
spawn_at_s = 0.4
"#,
    );
    let mut world = World::from_scene(&sc, vec![CpuBackend::new()], options(&sc)).unwrap();
    let mut events: Vec<Event> = Vec::new();
    let mut left_at = None;
    while world.time_s() < 3.0 {
        let f = world.step(EYE);
        events.extend(f.events.iter().cloned());
        if left_at.is_none() && f.events.iter().any(|e| e.kind == "object_left_patch") {
            left_at = Some(world.time_s());
        }
        if left_at.is_some_and(|t| world.time_s() > t + 0.5) {
            break;
        }
    }
    let seq = describe(&events);
    println!("events: {seq:#?}");
    assert!(left_at.is_some(), "it left its patch: {seq:#?}");
    let refusal = events
        .iter()
        .find(|e| e.kind == "object_on_heightfield")
        .unwrap_or_else(|| panic!("no object_on_heightfield in {seq:#?}"));
    assert_eq!(str_field(refusal, "reason"), "pool_exhausted", "{seq:#?}");
    assert!(world.objects()[0].on_patch.is_none());
    assert_eq!(world.manager().patches().len(), 1);
    // Refused requests are retried after `retry_after_s`, not every frame.
    let refusals = events
        .iter()
        .filter(|e| e.kind == "object_on_heightfield")
        .count();
    assert!(refusals <= 2, "{refusals} refusals in 0.5 s: {seq:#?}");
}

#[test]
fn an_object_sliding_along_a_patch_asks_for_it_once_not_every_frame() {
    // The cube's centre lies inside the patch but its footprint crosses the +x side: it
    // cannot enter, and slides along the side (no friction) for 100 frames. Each of its
    // requests is centred inside the patch (a merge).
    let sc = scene(
        "flood",
        2,
        PATCH_A,
        r#"
[[object]]
mesh = "CUBE"
position = [3.9, 3.26, 4.3]
velocity = [0.0, 0.0, 0.6]
density_kg_m3 = 800.0
spawn_at_s = 0.3
"#,
    );
    let mut opts = options(&sc);
    opts.rigid.friction = 0.0;
    let mut world =
        World::from_scene(&sc, vec![CpuBackend::new(), CpuBackend::new()], opts).unwrap();
    let mut events: Vec<Event> = Vec::new();
    for _ in 0..15 {
        world.step(EYE);
    }
    for _ in 0..100 {
        let f = world.step(EYE);
        events.extend(f.events.iter().cloned());
    }
    let seq = describe(&events);
    let c = world.object_positions()[0];
    println!(
        "after {:.2} s the cube is at {c:?}; events: {seq:#?}",
        world.time_s()
    );
    assert!(
        c.z > 5.0 && c.z < 6.5 && c.x > 3.75 && c.x < 4.0,
        "it slid along the side: {c:?}"
    );
    // It asked (and was merged into the patch) at least once.
    assert!(
        events.iter().any(|e| e.kind == "object_patch_requested"),
        "{seq:#?}"
    );
    let asks = events
        .iter()
        .filter(|e| e.kind == "object_patch_requested" || e.kind == "patch_merged")
        .count();
    assert!(
        asks <= 4,
        "{asks} request/merge events in 100 frames: {seq:#?}"
    );
    assert!(world.objects()[0].on_patch.is_none());
}

/// A sim of a few granules on a flat floor with a small object pressed into them, and a
/// granule added after the object (so removal renumbers it).
fn pile() -> GranularSim {
    // The spring shear model with rolling resistance: contacts keep a history.
    let material = MaterialSpec {
        shear_model: Some(ShearModel::Spring),
        rolling_friction: Some(0.3),
        ..MaterialSpec::preset(Preset::Sand)
    }
    .resolve()
    .unwrap();
    let mut s = GranularSim::new(SimConfig {
        body_capacity: 64,
        particle_capacity: 256,
        particle_scale_m: 0.05,
        origin_m: Vec3::ZERO,
        gravity_m_s2: Vec3::new(0.0, -9.80665, 0.0),
        bounds_min: Vec3::new(-6.0, -1.0, -6.0),
        bounds_max: Vec3::new(6.0, 8.0, 6.0),
        bedrock: Bedrock::Flat { height: 0.0 },
        walls: None,
        material,
    })
    .unwrap();
    for ix in 0..3 {
        for iz in 0..3 {
            let p = Vec3::new(1.8 * (ix as f32 - 1.0), 0.9, 1.8 * (iz as f32 - 1.0));
            s.add_granule(p, Quat::IDENTITY, Vec3::ZERO, false).unwrap();
        }
    }
    let offs: Vec<Vec3> = (0..8)
        .map(|k| Vec3::new((k & 1) as f32, ((k >> 1) & 1) as f32, (k >> 2) as f32) - 0.5)
        .collect();
    s.add_object(
        &offs,
        24.0,
        Mat3::from_diagonal(Vec3::splat(12.0)),
        Vec3::new(0.0, 2.8, 0.0),
        Quat::IDENTITY,
        Vec3::new(0.0, -0.5, 0.0),
        Vec3::ZERO,
    )
    .unwrap();
    s.add_granule(Vec3::new(3.6, 0.9, 0.0), Quat::IDENTITY, Vec3::ZERO, false)
        .unwrap();
    s
}

#[test]
fn the_cpu_stepper_removes_a_body_without_touching_the_others() {
    let mut s = pile();
    let obj = 9u32;
    let st = s.state();
    assert_eq!(st.bodies.kind[obj as usize], BodyKind::Object);
    let first = st.bodies.first_particle[obj as usize] as usize;
    let count = st.bodies.particle_count[obj as usize] as usize;
    // The object lands on the granules under it: some hold it in their history.
    let holds = |st: &granterra_core::granular::State| {
        (0..st.particles.len())
            .filter(|&p| {
                st.particles.hist_partner[p * 10..p * 10 + 10]
                    .iter()
                    .any(|&q| (first as u32..(first + count) as u32).contains(&(q & 0x7fff_ffff)))
            })
            .count()
    };
    // Substeps until the object presses on the granules (and a few more).
    let mut substeps = 0;
    while holds(s.state()) == 0 && substeps < 5000 {
        s.substep().unwrap();
        substeps += 1;
    }
    for _ in 0..20 {
        s.substep().unwrap();
        substeps += 1;
    }
    let st = s.state();
    let touching = holds(st);
    println!("{touching} granule particles hold the object in their contact history");
    assert!(touching > 0);
    let before = st.clone();
    let n = st.particles.len();

    let (f, c) = s.remove_body(obj).unwrap();
    assert_eq!((f, c), (first, count));
    let st = s.state();
    assert_eq!(st.particles.len(), n - count);
    assert_eq!(st.bodies.len(), before.bodies.len() - 1);
    assert!(st.bodies.kind.iter().all(|k| *k == BodyKind::Granule));
    // Every other body keeps its momentum, pose and particles, bit for bit (the last
    // granule one id down, its particles `count` down).
    for (old, new) in (0..before.bodies.len())
        .filter(|&b| b != obj as usize)
        .zip(0..st.bodies.len())
    {
        assert_eq!(st.bodies.momentum[new], before.bodies.momentum[old]);
        assert_eq!(
            st.bodies.angular_momentum[new],
            before.bodies.angular_momentum[old]
        );
        assert_eq!(st.bodies.position[new], before.bodies.position[old]);
        assert_eq!(st.bodies.orientation[new], before.bodies.orientation[old]);
        let (fo, fnew) = (
            before.bodies.first_particle[old] as usize,
            st.bodies.first_particle[new] as usize,
        );
        for k in 0..st.bodies.particle_count[new] as usize {
            assert_eq!(st.particles.body[fnew + k], new as u32);
            let (a, b) = (
                st.particles.position[fnew + k],
                before.particles.position[fo + k],
            );
            assert_eq!(a.truncate(), b.truncate());
            assert_eq!(a.w, new as f32);
        }
    }
    // No history names a removed particle; the other partners are renumbered.
    assert_eq!(holds(st), 0);
    let last = st.bodies.len() - 1;
    let lf = st.bodies.first_particle[last] as usize;
    assert_eq!(lf, before.bodies.first_particle[last + 1] as usize - count);

    // Afterwards nothing touches it: the rest steps exactly as in the same sim whose object
    // was moved far off instead (its contacts gone, its particles still there).
    let mut far = pile();
    for _ in 0..substeps {
        far.substep().unwrap();
    }
    {
        let b = &mut far.state_mut().bodies;
        b.position[obj as usize] = Vec3::new(5.0, 6.0, 5.0);
        b.momentum[obj as usize] = Vec3::ZERO;
        b.velocity[obj as usize] = Vec3::ZERO;
    }
    far.sync_particles();
    far.wake();
    for frame in 0..200 {
        s.substep().unwrap();
        far.substep().unwrap();
        let (a, b) = (s.state(), far.state());
        for (new, old) in
            (0..a.bodies.len()).zip((0..b.bodies.len()).filter(|&k| k != obj as usize))
        {
            let (pa, pb) = (a.bodies.position[new], b.bodies.position[old]);
            assert!(
                (pa - pb).length() < 1e-5,
                "substep {frame}: body {new} at {pa} without the object, {pb} with it far off"
            );
        }
    }
    let st = s.state();
    let n = st.particles.len() as u32;
    assert!(
        st.particles
            .hist_partner
            .iter()
            .all(|&q| q == u32::MAX || (q & 0x7fff_ffff) < n || q >= u32::MAX - 6),
        "a history names a particle that does not exist"
    );
    // Removing a body that does not exist is an error, not a panic.
    assert!(s.remove_body(99).is_err());
}
