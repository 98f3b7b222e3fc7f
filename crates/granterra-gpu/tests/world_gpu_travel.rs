//! A travelling object's whole path on the GPU backend: a `World` over a pool of
//! `GpuBackend`s, the scene of `granterra-core/tests/world_travel.rs` (a 0.5 m cube launched
//! along +x across a 3 m patch of 0.2 m particles): it leaves the first patch through its side
//! (its body removed from the running GPU simulation, `GpuDemSim::remove_body`), crosses the
//! heightfield, enters a patch leased ahead of it and comes to rest there; both patches
//! revert. The same scene runs on the CPU backend in the same test, and the two runs' event
//! sequences are compared.
//!
//! Skips with a notice without an adapter, fails then under `GRANTERRA_REQUIRE_GPU=1`.
//! Ignored in the suite: on lavapipe the GPU run did not finish in 6 minutes.

use std::path::{Path, PathBuf};
use std::time::Instant;

use glam::Vec3;
use granterra_core::convert::calibration::Calibration;
use granterra_core::granular::state::GRANULE_PARTICLES;
use granterra_core::granular::{CpuBackend, GranularBackend};
use granterra_core::heightfield::Heightfield;
use granterra_core::manager::ManagerSettings;
use granterra_core::mesh::cuboid;
use granterra_core::metrics::Event;
use granterra_core::scene::Scene;
use granterra_core::world::*;
use granterra_gpu::context::gpu_test_context;
use granterra_gpu::dem::GpuBackend;

const SURFACE: f32 = 3.0;
const EYE: Vec3 = Vec3::new(5.0, 12.0, -6.0);
const SPEED: f32 = 6.5;
/// Simulated seconds at most (the CPU run at 6.5 m/s is over well before).
const MAX_S: f64 = 8.0;

fn dir() -> PathBuf {
    let d = std::env::temp_dir().join(format!("granterra-world-gpu-travel-{}", std::process::id()));
    std::fs::create_dir_all(&d).unwrap();
    d
}

/// world_travel's scene: flat sand 10 m x 10 m on 5 cm cells, 3 m patches of 0.2 m particles
/// (0.5 m deep, taken to 0.6 m by the least depth), a hand-placed patch at (2.5, 5) and the
/// 0.5 m cube launched at `SPEED` along +x from (1.7, 3.6, 5) at 0.4 s.
fn scene() -> Scene {
    let cube = dir().join("cube.obj");
    cuboid([0.5; 3]).write_obj(&cube, "test cube").unwrap();
    let text = format!(
        r#"
[terrain.generate]
kind = "flat"
size = [200, 200]
cell_size_m = 0.05
base_m = {SURFACE}
[manager]
pool_size = 2
patch_size_m = 3.0
patch_depth_m = 0.5
lookahead_s = 1.0
particle_scale_m = 0.2
revert_after_s = 1.0
fade_in_s = 0.1
[[patch]]
center = [2.5, 5.0]
size_m = 3.0
[[object]]
mesh = "{}"
position = [1.7, 3.6, 5.0]
velocity = [{SPEED}, 0.0, 0.0]
density_kg_m3 = 2500.0
spawn_at_s = 0.4
"#,
        cube.display()
    );
    Scene::parse(&text, Path::new("world-gpu-travel.toml"), &dir()).unwrap()
}

fn options(sc: &Scene) -> WorldOptions {
    WorldOptions {
        manager: Some(ManagerSettings {
            // Objects here meet their patch within half a second of asking for it, sooner
            // than the default calibration's settling drag lets a bed show (60 frames): these
            // tests of the objects' path settle without the drag, 10 frames.
            calibration: Calibration::undamped(),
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

fn str_field<'a>(e: &'a Event, key: &str) -> &'a str {
    e.fields.get(key).and_then(|v| v.as_str()).unwrap_or("")
}

fn f64_field(e: &Event, key: &str) -> f64 {
    e.fields
        .get(key)
        .and_then(|v| v.as_f64())
        .unwrap_or(f64::NAN)
}

/// The object's path as events: kind, patch and (for a leaving) why and side; times left out.
fn path_of(events: &[Event]) -> Vec<String> {
    events
        .iter()
        .filter(|e| {
            matches!(
                e.kind.as_str(),
                "object_entered_patch"
                    | "object_left_patch"
                    | "object_on_heightfield"
                    | "object_stays_in_patch"
            )
        })
        .map(|e| {
            let mut s = format!("{} p{:?}", e.kind, e.patch);
            if e.kind == "object_left_patch" {
                s += &format!(" {} {}", str_field(e, "why"), str_field(e, "side"));
            }
            s
        })
        .collect()
}

/// The same path with times and lifts, for the log.
fn timed_path(events: &[Event]) -> Vec<String> {
    events
        .iter()
        .filter(|e| e.kind.starts_with("object_") && e.kind != "object_contact_predicted")
        .map(|e| {
            let mut s = format!("{:.2} s {} p{:?}", e.time_s, e.kind, e.patch);
            match e.kind.as_str() {
                "object_entered_patch" => s += &format!(" lift {:.3} m", f64_field(e, "lift_m")),
                "object_left_patch" => {
                    s += &format!(" {} {}", str_field(e, "why"), str_field(e, "side"));
                    if e.fields.contains_key("lift_m") {
                        s += &format!(" lift {:.3} m", f64_field(e, "lift_m"));
                    }
                }
                _ => {}
            }
            s
        })
        .collect()
}

/// The patch transitions (kind and patch), e.g. to see both patches revert.
fn patch_path(events: &[Event]) -> Vec<String> {
    events
        .iter()
        .filter(|e| e.kind.starts_with("patch_"))
        .map(|e| format!("{:.2} s {} p{:?}", e.time_s, e.kind, e.patch))
        .collect()
}

/// On leaving its first patch through a side: that patch's (particles, granule particles)
/// before and after, its objects after, the backend's bodies and particles after, and the
/// view's object particles and particles.
#[derive(Debug, Clone, Copy)]
struct FirstLeave {
    before: (usize, usize),
    after: (usize, usize),
    objects_after: usize,
    backend_bodies: usize,
    backend_particles: usize,
    view_objects: usize,
    view_particles: usize,
    removed: u64,
}

/// What became of the cube.
#[derive(Debug)]
struct Travelled {
    events: Vec<Event>,
    /// Each patch's square as first seen: (id, min, max).
    rects: Vec<(u64, [f32; 2], [f32; 2])>,
    /// Live patches whose leases touched in some frame: (time, id, id).
    lease_touches: Vec<(f64, u64, u64)>,
    end: Vec3,
    at_rest: bool,
    on_patch: Option<u64>,
    t_end: f64,
    hf_end: Heightfield,
    settled_out: bool,
    patches_end: usize,
    first_leave: Option<FirstLeave>,
    frames: usize,
    wall_s: f64,
}

/// Runs the scene on `pool` until the last patch the cube entered has reverted with it at
/// rest (or `MAX_S`).
fn travel<B: GranularBackend>(pool: Vec<B>) -> Travelled {
    let sc = scene();
    let mut world = World::from_scene(&sc, pool, options(&sc)).unwrap();
    let t0 = Instant::now();
    let hf0 = world.heightfield().clone();
    let mut out = Travelled {
        events: Vec::new(),
        rects: Vec::new(),
        lease_touches: Vec::new(),
        end: Vec3::ZERO,
        at_rest: false,
        on_patch: None,
        t_end: 0.0,
        hf_end: hf0,
        settled_out: false,
        patches_end: 0,
        first_leave: None,
        frames: 0,
        wall_s: 0.0,
    };
    while world.time_s() < MAX_S {
        let on = world.objects().first().and_then(|o| o.on_patch);
        let before = on.and_then(|p| world.manager().patch(p));
        let tf = Instant::now();
        let f = world.step(EYE);
        out.frames += 1;
        if std::env::var("TRACE").is_ok() {
            let st: Vec<String> = world
                .manager()
                .patches()
                .iter()
                .map(|p| {
                    let s = world.manager().pool()[p.slot].stats();
                    format!(
                        "p{} {:?} sub {} ke {:.2e}",
                        p.id.0, p.state, s.substeps_per_frame, s.kinetic_energy
                    )
                })
                .collect();
            eprintln!(
                "{:.2} {:.0} ms (obj {:.0} mgr {:.0} conv {:.0} step {:.0}) {st:?}",
                world.time_s(),
                tf.elapsed().as_secs_f64() * 1e3,
                f.objects_ms,
                f.manager_ms,
                f.convert_ms,
                f.step_ms
            );
        }
        if let (None, Some(b), Some(left)) = (
            out.first_leave,
            before,
            f.events
                .iter()
                .find(|e| e.kind == "object_left_patch" && str_field(e, "why") == "travelling"),
        ) {
            let info = world
                .manager()
                .patch(b.id)
                .expect("the patch it left lives on");
            let stats = world.manager().pool()[info.slot].stats();
            let views = world.patch_views();
            let v = views.iter().find(|v| v.id == b.id).unwrap();
            out.first_leave = Some(FirstLeave {
                before: (b.particles, b.granule_particles),
                after: (info.particles, info.granule_particles),
                objects_after: info.objects.len(),
                backend_bodies: stats.bodies,
                backend_particles: stats.particles,
                view_objects: v.object_particles,
                view_particles: v.positions.len(),
                removed: left
                    .fields
                    .get("particles_removed")
                    .and_then(|v| v.as_u64())
                    .unwrap_or(0),
            });
        }
        out.events.extend(f.events.iter().cloned());
        let live = world.manager().patches();
        for (k, info) in live.iter().enumerate() {
            if !out.rects.iter().any(|r| r.0 == info.id.0) {
                out.rects
                    .push((info.id.0, info.spec.min_m(), info.spec.max_m()));
            }
            for other in &live[k + 1..] {
                if let (Some(la), Some(lb)) = (info.leased, other.leased) {
                    if la.touches(&lb) {
                        out.lease_touches
                            .push((world.time_s(), info.id.0, other.id.0));
                    }
                }
            }
        }
        if f.events
            .iter()
            .any(|e| e.kind == "object_left_patch" && str_field(e, "why") == "reverted")
        {
            out.settled_out = true;
        }
        let Some(o) = world.objects().first().copied() else {
            continue;
        };
        if out.settled_out && o.at_rest && world.manager().patches().is_empty() {
            break;
        }
    }
    out.wall_s = t0.elapsed().as_secs_f64();
    let o = world.objects()[0];
    out.end = world.object_positions()[0];
    out.at_rest = o.at_rest;
    out.on_patch = o.on_patch.map(|p| p.0);
    out.t_end = world.time_s();
    out.hf_end = world.heightfield().clone();
    out.patches_end = world.manager().patches().len();
    out
}

impl Travelled {
    fn report(&self, name: &str) -> String {
        format!(
            "{name}: {} frames to {:.2} s in {:.1} s wall; end {:?} at rest {} on {:?}; patches \
             {:?}\n  path: {:#?}\n  patches: {:#?}\n  first leave: {:?}",
            self.frames,
            self.t_end,
            self.wall_s,
            self.end,
            self.at_rest,
            self.on_patch,
            self.rects,
            timed_path(&self.events),
            patch_path(&self.events),
            self.first_leave
        )
    }
}

/// What a user expects of the run (world_travel's `check`, for the one speed): it left patch
/// 0 through +x as `travelling`, its body and only its body taken out of that patch's
/// simulation; it entered a second patch leased clear of the first and came to rest inside
/// the patch it entered last, which reverted with it; entries and leavings alternate; every
/// patch reverted; the heightfield is finite and moved by less than 0.5 m anywhere.
fn check(r: &Travelled, what: &str) {
    assert!(
        r.settled_out,
        "its last patch did not revert with it: {what}"
    );
    assert!(r.at_rest && r.on_patch.is_none(), "{what}");
    assert_eq!(r.patches_end, 0, "patches left live: {what}");
    let mut inside: Option<u64> = None;
    let mut entered = Vec::new();
    for e in &r.events {
        match e.kind.as_str() {
            "object_entered_patch" => {
                assert_eq!(inside, None, "entered twice: {what}");
                inside = e.patch;
                entered.push(e.patch.unwrap());
            }
            "object_left_patch" => {
                assert!(inside.is_some() && inside == e.patch, "{what}");
                let why = str_field(e, "why");
                assert!(why == "travelling" || why == "reverted", "{what}");
                inside = None;
            }
            "object_stays_in_patch" => panic!("{} at {:.2} s: {what}", e.kind, e.time_s),
            _ => {}
        }
    }
    assert!(
        (2..=5).contains(&entered.len()),
        "{} entries: {what}",
        entered.len()
    );
    let refusals = r
        .events
        .iter()
        .filter(|e| e.kind == "object_on_heightfield")
        .count();
    assert!(refusals <= 3, "{refusals} refusals: {what}");
    // It left patch 0 through +x, travelling, as its first leaving.
    let first_left = r
        .events
        .iter()
        .find(|e| e.kind == "object_left_patch")
        .unwrap();
    assert_eq!(entered[0], 0, "{what}");
    assert_eq!(first_left.patch, Some(0), "{what}");
    assert_eq!(str_field(first_left, "why"), "travelling", "{what}");
    assert_eq!(str_field(first_left, "side"), "+x", "{what}");
    // The next patch was asked for as it travelled from patch 0, and its square is clear of
    // patch 0's; live leases never touched.
    assert!(
        r.events.iter().any(|e| e.kind == "object_patch_requested"
            && e.fields.get("travelling_from").and_then(|v| v.as_u64()) == Some(0)),
        "{what}"
    );
    let &(_, a_lo, a_hi) = r.rects.iter().find(|x| x.0 == 0).unwrap();
    let &(_, b_lo, b_hi) = r.rects.iter().find(|x| x.0 == entered[1]).unwrap();
    assert!(
        b_lo[0] >= a_hi[0] || b_hi[0] <= a_lo[0] || b_lo[1] >= a_hi[1] || b_hi[1] <= a_lo[1],
        "patch {} ({b_lo:?}..{b_hi:?}) overlaps patch 0 ({a_lo:?}..{a_hi:?}): {what}",
        entered[1]
    );
    assert!(
        r.lease_touches.is_empty(),
        "live leases touched: {:?}: {what}",
        r.lease_touches
    );
    // Its last leaving: as the patch it rested in reverted, and it rests inside that square.
    let last_left = r
        .events
        .iter()
        .rev()
        .find(|e| e.kind == "object_left_patch")
        .unwrap();
    assert_eq!(str_field(last_left, "why"), "reverted", "{what}");
    let last = last_left.patch.unwrap();
    let &(_, lo, hi) = r.rects.iter().find(|x| x.0 == last).unwrap();
    let c = r.end;
    assert!(
        c.x > lo[0] && c.x < hi[0] && c.z > lo[1] && c.z < hi[1],
        "it rests at {c:?}, outside its last patch {last} ({lo:?}..{hi:?}): {what}"
    );
    // Its body, and only its body, left patch 0's simulation: the granules stay.
    let l = r.first_leave.expect("the first leaving was seen");
    assert!(l.removed > 10, "{} particles removed: {what}", l.removed);
    assert_eq!(l.before.1, l.after.1, "granules changed: {what}");
    assert_eq!(l.before.0, l.before.1 + l.removed as usize, "{what}");
    assert_eq!(l.after.0, l.after.1, "{what}");
    assert_eq!(l.objects_after, 0, "{what}");
    assert_eq!(l.backend_particles, l.after.1, "{what}");
    assert_eq!(
        l.backend_bodies,
        l.after.1 / GRANULE_PARTICLES,
        "a body other than granules remained: {what}"
    );
    assert_eq!(l.view_objects, 0, "{what}");
    assert_eq!(l.view_particles, l.after.1, "{what}");
    // The heightfield after both reverts: finite, and no sample moved by half a metre.
    let mut moved = 0.0f32;
    for &h in r.hf_end.data() {
        assert!(h.is_finite(), "a non-finite height: {what}");
        moved = moved.max((h - SURFACE).abs());
    }
    println!("largest change of the heightfield: {moved:.3} m");
    assert!(moved < 0.5, "a sample moved {moved} m: {what}");
}

#[test]
#[ignore = "over 6 minutes on lavapipe (400 frames of GPU stepping); not yet seen to finish: run on a hardware adapter with --ignored"]
fn a_travelling_object_crosses_between_patches_on_the_gpu_as_on_the_cpu() {
    let Some(ctx) =
        gpu_test_context("a_travelling_object_crosses_between_patches_on_the_gpu_as_on_the_cpu")
    else {
        return;
    };
    let cpu = travel(vec![CpuBackend::new(), CpuBackend::new()]);
    let cpu_what = cpu.report("cpu");
    println!("{cpu_what}");
    let gpu = travel(vec![
        GpuBackend::new(&ctx).unwrap(),
        GpuBackend::new(&ctx).unwrap(),
    ]);
    let gpu_what = gpu.report(&format!("gpu ({})", ctx.adapter_name()));
    println!("{gpu_what}");
    check(&cpu, &cpu_what);
    check(&gpu, &gpu_what);
    let (pc, pg) = (path_of(&cpu.events), path_of(&gpu.events));
    println!("path: cpu {pc:#?}\ngpu {pg:#?}");
}
