//! World runs through the binary: a shrunk scene with an object on the CPU backend goes through
//! a patch's whole life (every transition in events.jsonl, the stutter ratio in summary.json,
//! the columns in metrics.csv, the object's dent in heightfield.npy); bad world fields end in
//! one line; a tiny headless render on whatever adapter there is; and the paper's three scenes
//! at full size hold the paper's particle counts.

use std::path::{Path, PathBuf};
use std::process::Output;

use granterra_core::convert::{PatchSpec, ToGranulesOptions, to_granules};
use granterra_core::heightfield::io;
use granterra_core::mesh::{ShellOptions, TriMesh, build_shell};
use granterra_core::metrics::CSV_COLUMNS;
use granterra_core::scene::{CameraPose, Scene, frame_terrain};

mod common;
use common::*;

/// A fresh folder for one test.
fn temp_dir(name: &str) -> PathBuf {
    fresh_dir("cli-world", name)
}

fn repo() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../..")
}

/// A small world: flat sand, one barrel dropped onto it, a patch that reverts one second after
/// the barrel comes to rest.
fn small_scene(extra: &str) -> String {
    let barrel = repo().join("assets/models/barrel.obj");
    format!(
        r#"
[terrain.generate]
kind = "flat"
size = [65, 65]
cell_size_m = 0.25
base_m = 2.0

[manager]
pool_size = 2
patch_size_m = 3.0
patch_depth_m = 0.5
particle_scale_m = 0.1
revert_after_s = 1.0
fade_in_s = 0.5

[[object]]
mesh = "{}"
scale = 1.0
density_kg_m3 = 1500.0
position = [8.0, 3.0, 8.0]
spawn_at_s = 0.1

[camera]
position = [4.0, 6.0, 4.0]
look_at = [8.0, 2.0, 8.0]

[run]
seconds = 12.0
frames_every = 0
{extra}
"#,
        barrel.display()
    )
}

fn read_json(path: &Path) -> serde_json::Value {
    let text = std::fs::read_to_string(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    serde_json::from_str(&text).unwrap_or_else(|e| panic!("{}: {e}", path.display()))
}

fn events(path: &Path) -> Vec<serde_json::Value> {
    std::fs::read_to_string(path)
        .unwrap()
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect()
}

#[test]
fn a_shrunk_world_goes_through_a_whole_cycle_and_keeps_the_dent() {
    let dir = temp_dir("cycle");
    let scene = dir.join("small.toml");
    std::fs::write(&scene, small_scene("")).unwrap();
    let out = dir.join("out");
    let o = run(
        &[
            "run",
            scene.to_str().unwrap(),
            "--backend",
            "cpu",
            "--no-render",
            "--shrink",
            "0.5",
            "--out",
            out.to_str().unwrap(),
        ],
        &dir,
    );
    assert!(o.status.success(), "stderr: {}", stderr(&o));

    // Every transition of the lifecycle, in order for the patch.
    let ev = events(&out.join("events.jsonl"));
    assert_eq!(ev[0]["kind"], "run_started");
    assert_eq!(ev.last().unwrap()["kind"], "run_finished");
    let transitions: Vec<(String, String)> = ev
        .iter()
        .filter(|e| e["kind"] == "patch_transition")
        .map(|e| {
            (
                e["from"].as_str().unwrap().to_owned(),
                e["to"].as_str().unwrap().to_owned(),
            )
        })
        .collect();
    for (from, to) in [
        ("free", "staging"),
        ("staging", "settling"),
        ("settling", "fading_in"),
        ("fading_in", "active"),
        ("active", "at_rest"),
        ("reverting", "free"),
    ] {
        assert!(
            transitions.iter().any(|(f, t)| f == from && t == to),
            "no {from} -> {to} in {transitions:?}"
        );
    }
    assert!(
        transitions.iter().any(|(_, t)| t == "reverting"),
        "no revert in {transitions:?}"
    );
    // Each revert's splice reports the sand over the samples it touched: the same sand
    // within the round trips' 1 %.
    let reverted: Vec<&serde_json::Value> = ev
        .iter()
        .filter(|e| e["kind"] == "patch_transition" && e["reason"] == "reverted")
        .collect();
    let spliced: Vec<&serde_json::Value> =
        ev.iter().filter(|e| e["kind"] == "patch_spliced").collect();
    assert_eq!(spliced.len(), reverted.len(), "one splice a revert");
    for (s, r) in spliced.iter().zip(&reverted) {
        assert_eq!(s["patch"], r["patch"]);
        let before = s["volume_before_m3"].as_f64().unwrap();
        let after = s["volume_after_m3"].as_f64().unwrap();
        assert!(before > 0.0, "{s}");
        assert!((after / before - 1.0).abs() <= 0.01, "{s}");
    }
    assert!(
        ev.iter().any(|e| e["kind"] == "object_spawned"),
        "no object_spawned event"
    );
    let times: Vec<f64> = ev.iter().map(|e| e["time_s"].as_f64().unwrap()).collect();
    assert!(
        times.windows(2).all(|w| w[0] <= w[1]),
        "events out of order"
    );

    // metrics.csv: the header, one row per frame with every column.
    let csv = std::fs::read_to_string(out.join("metrics.csv")).unwrap();
    let mut lines = csv.lines();
    assert_eq!(lines.next().unwrap(), CSV_COLUMNS.join(","));
    let rows: Vec<Vec<f64>> = lines
        .map(|l| l.split(',').map(|v| v.parse().unwrap()).collect())
        .collect();
    assert_eq!(rows.len(), 600);
    assert!(rows.iter().all(|r| r.len() == CSV_COLUMNS.len()));
    let col = |name: &str| CSV_COLUMNS.iter().position(|c| *c == name).unwrap();
    assert!(rows.iter().any(|r| r[col("particles_active")] > 0.0));
    assert!(rows.iter().any(|r| r[col("patches_settling")] > 0.0));
    assert!(rows.iter().any(|r| r[col("patches_active")] > 0.0));
    assert!(rows.iter().any(|r| r[col("convert_ms")] > 0.0));
    assert!(rows.iter().all(|r| r[col("objects")] <= 1.0));
    assert!(rows.iter().any(|r| r[col("sim_bytes")] > 0.0));
    // The binary counts its heap: never empty, and at its largest it holds the pooled
    // simulations (on the CPU backend they are host memory).
    let most = |name: &str| rows.iter().map(|r| r[col(name)]).fold(0.0, f64::max);
    assert!(rows.iter().all(|r| r[col("heap_bytes")] > 0.0));
    assert!(
        most("heap_bytes") >= most("sim_bytes"),
        "the heap under the simulations"
    );
    // Every contact of the run kept its history (the barrel landing included).
    assert!(rows.iter().all(|r| r[col("history_overflow")] == 0.0));
    // A frame's contact passes are those of its stepped patch frames: none without one.
    for r in &rows {
        let stepped = r[col("patch_frames_stepped")] > 0.0;
        assert_eq!(r[col("contact_passes")] > 0.0, stepped, "{r:?}");
    }

    // summary.json: the stutter ratio of the conversions, the backend, the shrink.
    let summary = read_json(&out.join("summary.json"));
    assert_eq!(summary["backend"], "cpu");
    assert!(summary["adapter"].is_null());
    assert_eq!(summary["shrink"], 0.5);
    assert_eq!(summary["history_overflow"], 0);
    let passes = |k: &str| summary[k].as_u64().unwrap();
    assert!(passes("contact_passes_median") > 0);
    assert!(passes("contact_passes_max") >= passes("contact_passes_median"));
    let stutter = summary["stutter_ratio"].as_f64().expect("a stutter ratio");
    assert!(
        stutter >= 1.0,
        "worst converting frame below the median: {stutter}"
    );
    assert!(summary["conversion_frames"].as_u64().unwrap() >= 2);
    assert!(summary["particles_peak"].as_u64().unwrap() > 100);
    for f in [
        "plots/frame_rate.png",
        "plots/memory.png",
        "plots/patches.png",
    ] {
        assert!(out.join(f).is_file(), "{f} missing");
    }

    // The dent: the barrel's shell displaced sand that the revert wrote into the heightfield.
    let meta = read_json(&out.join("heightfield.json"));
    assert_eq!(meta["width"], 65);
    let opts = io::LoadOptions {
        cell_size_m: 0.25,
        ..Default::default()
    };
    let hf = io::load(&out.join("heightfield.npy"), &opts).unwrap();
    // Where the barrel lay when its patch reverted (it may roll a little on the bed).
    let left = ev
        .iter()
        .find(|e| e["kind"] == "object_left_patch")
        .expect("the barrel leaves its patch on revert");
    let (bx, bz) = (
        left["position_m"][0].as_f64().unwrap() as f32,
        left["position_m"][2].as_f64().unwrap() as f32,
    );
    assert!(
        (bx - 8.0).abs() < 1.5 && (bz - 8.0).abs() < 1.5,
        "the barrel left its patch at ({bx}, {bz})"
    );
    let mut lowest = f32::INFINITY;
    let mut highest = f32::NEG_INFINITY;
    for z in 0..hf.depth() {
        for x in 0..hf.width() {
            let (wx, wz) = (x as f32 * 0.25, z as f32 * 0.25);
            let h = hf.get(x, z);
            if (wx - bx).abs() <= 0.5 && (wz - bz).abs() <= 0.5 {
                lowest = lowest.min(h);
            }
            highest = highest.max(h);
        }
    }
    assert!(
        lowest < 2.0 - 0.02,
        "no dent under the barrel at ({bx}, {bz}): lowest height {lowest} (flat at 2.0)"
    );
    assert!(highest < 3.0, "terrain grew to {highest}");
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn a_realtime_run_paces_its_frames_to_twenty_milliseconds() {
    let dir = temp_dir("realtime");
    let scene = dir.join("small.toml");
    std::fs::write(&scene, small_scene("")).unwrap();
    let out = dir.join("out");
    let o = run(
        &[
            "run",
            scene.to_str().unwrap(),
            "--backend",
            "cpu",
            "--no-render",
            "--shrink",
            "0.5",
            "--seconds",
            "1.0",
            "--realtime",
            "--out",
            out.to_str().unwrap(),
        ],
        &dir,
    );
    assert!(o.status.success(), "stderr: {}", stderr(&o));
    // metrics.csv times each frame's work; paced, the run lasts at least the longer of that
    // and 20 ms per frame (unpaced it lasts about the sum of the work).
    let csv = std::fs::read_to_string(out.join("metrics.csv")).unwrap();
    let mut lines = csv.lines();
    let header: Vec<&str> = lines.next().unwrap().split(',').collect();
    let col = header.iter().position(|h| *h == "frame_ms").unwrap();
    let work: Vec<f64> = lines
        .map(|l| l.split(',').nth(col).unwrap().parse().unwrap())
        .collect();
    assert_eq!(work.len(), 50);
    let paced_s: f64 = work.iter().map(|w| w.max(20.0)).sum::<f64>() / 1e3;
    let work_s: f64 = work.iter().sum::<f64>() / 1e3;
    let summary = read_json(&out.join("summary.json"));
    let wall_s = summary["wall_time_s"].as_f64().unwrap();
    println!("wall {wall_s:.3} s, frames' work {work_s:.3} s, paced at least {paced_s:.3} s");
    assert!(
        wall_s >= 0.99 * paced_s,
        "wall {wall_s} s < paced {paced_s} s"
    );
    // Each frame's interval is its work and its wait for the next tick: at least 20 ms, and
    // the work's own where that overran; the paced ratio is taken over the intervals.
    let iv = header.iter().position(|h| *h == "interval_ms").unwrap();
    let intervals: Vec<f64> = csv
        .lines()
        .skip(1)
        .map(|l| l.split(',').nth(iv).unwrap().parse().unwrap())
        .collect();
    for (i, w) in intervals.iter().zip(&work) {
        assert!(*i >= w.max(19.9) - 1e-3, "interval {i} ms, work {w} ms");
    }
    let median = summary["interval_ms"]["median"].as_f64().unwrap();
    assert!(median >= 19.9, "median interval {median} ms");
    assert!(summary["stutter_ratio_paced"].as_f64().unwrap() >= 1.0);
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn events_are_streamed_so_a_killed_run_keeps_them() {
    // A run far longer than the test waits: events.jsonl fills while it runs, and after a
    // kill every line is still a whole JSON object.
    let dir = temp_dir("stream");
    let scene = dir.join("small.toml");
    std::fs::write(
        &scene,
        small_scene("").replace("seconds = 12.0", "seconds = 600.0"),
    )
    .unwrap();
    let out = dir.join("out");
    let mut child = bin()
        .args([
            "run",
            scene.to_str().unwrap(),
            "--backend",
            "cpu",
            "--no-render",
            "--shrink",
            "0.5",
            "--out",
            out.to_str().unwrap(),
        ])
        .current_dir(&dir)
        .env_remove("DISPLAY")
        .env_remove("WAYLAND_DISPLAY")
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::null())
        .spawn()
        .expect("the binary starts");
    let file = out.join("events.jsonl");
    let start = std::time::Instant::now();
    // Wait for the object's entry into its patch (a few seconds of simulated time).
    let mut seen = String::new();
    while start.elapsed().as_secs() < 120 {
        seen = std::fs::read_to_string(&file).unwrap_or_default();
        if seen.contains("object_entered_patch") {
            break;
        }
        if let Ok(Some(status)) = child.try_wait() {
            panic!("the run ended early ({status}); events: {seen}");
        }
        std::thread::sleep(std::time::Duration::from_millis(100));
    }
    child.kill().unwrap();
    child.wait().unwrap();
    assert!(
        seen.contains("object_entered_patch"),
        "no entry in 120 s; events so far: {seen}"
    );
    let ev = events(&file);
    assert_eq!(ev[0]["kind"], "run_started");
    assert!(ev.iter().any(|e| e["kind"] == "patch_transition"));
    assert!(ev.iter().any(|e| e["kind"] == "object_entered_patch"));
    assert!(
        !ev.iter().any(|e| e["kind"] == "run_finished"),
        "the run was killed before its end"
    );
    // One request for the barrel's patch, not one per frame.
    let asks = ev
        .iter()
        .filter(|e| e["kind"] == "object_patch_requested" || e["kind"] == "patch_merged")
        .count();
    assert!(asks <= 4, "{asks} request/merge lines");
}

#[test]
fn bad_world_fields_and_flags_give_one_line_errors() {
    let dir = temp_dir("bad");
    let p = dir.join("count.toml");
    std::fs::write(&p, small_scene("")).unwrap();
    for (flag, expect) in [("0", "--shrink: 0 is not a fraction"), ("2", "--shrink: 2")] {
        let line = one_line_error(&run(
            &[
                "run",
                p.to_str().unwrap(),
                "--backend",
                "cpu",
                "--no-render",
                "--shrink",
                flag,
            ],
            &dir,
        ));
        assert!(line.contains(expect), "{line}");
    }
    // Scene fields: each error names the file and the field.
    let edits: [(&str, &str, &str, &str); 3] = [
        (
            "bands.toml",
            "particle_scale_m = 0.1\n",
            "scale_bands = [[0.0, 0.1], [0.0, 0.2]]\n",
            "manager.scale_bands[1]",
        ),
        (
            "repeat.toml",
            "spawn_at_s = 0.1\n",
            "spawn_at_s = 0.1\nrepeat_every_s = 1.0\nrepeat_count = 0\n",
            "object[0].repeat_count",
        ),
        (
            "block.toml",
            "[camera]",
            "[[block]]\nshape = \"box\"\nmin = [7.0, 2.0, 7.0]\nmax = [7.5, 2.5, 7.5]\n\
             particle_scale_m = 0.1\n\n[camera]",
            "block",
        ),
    ];
    for (file, from, to, field) in edits {
        let p = dir.join(file);
        let text = small_scene("").replacen(from, to, 1);
        assert_ne!(text, small_scene(""), "{file}: the edit did not apply");
        std::fs::write(&p, text).unwrap();
        let line = one_line_error(&run(
            &[
                "run",
                p.to_str().unwrap(),
                "--backend",
                "cpu",
                "--no-render",
            ],
            &dir,
        ));
        assert!(line.contains(file), "{line}");
        assert!(line.contains(field), "{line}");
    }
    // A compositing clap does not know: a usage error (exit 2), not a panic.
    let p = dir.join("count.toml");
    let o = run(
        &["run", p.to_str().unwrap(), "--compositing", "blend"],
        &dir,
    );
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
    assert!(stderr(&o).contains("paper"), "{}", stderr(&o));
    std::fs::remove_dir_all(&dir).ok();
}

/// True (after printing a notice) when a GPU run failed for want of an adapter and GPU tests
/// are not required.
fn no_adapter(o: &Output, test: &str) -> bool {
    let err = stderr(o);
    if !o.status.success() && err.contains("no GPU adapter found") {
        if std::env::var("GRANTERRA_REQUIRE_GPU").as_deref() == Ok("1") {
            panic!("{test}: GRANTERRA_REQUIRE_GPU=1 but no adapter: {err}");
        }
        eprintln!("skipping {test}: no GPU adapter (install mesa-vulkan-drivers)");
        return true;
    }
    false
}

/// `granterra run SCENE` on the CPU at a 0.3 shrink for `seconds`, drawn at 96 x 64, with
/// `extra` arguments.
fn tiny_rendered_run(scene: &Path, seconds: &str, extra: &[&str], dir: &Path) -> Output {
    let mut args = vec![
        "run",
        scene.to_str().unwrap(),
        "--backend",
        "cpu",
        "--shrink",
        "0.3",
        "--seconds",
        seconds,
        "--width",
        "96",
        "--height",
        "64",
    ];
    args.extend_from_slice(extra);
    run(&args, dir)
}

#[test]
fn a_tiny_headless_world_render_writes_frames_in_both_compositings() {
    let dir = temp_dir("render");
    let scene = dir.join("small.toml");
    std::fs::write(&scene, small_scene("")).unwrap();
    for mode in ["paper", "masked"] {
        let out = dir.join(mode);
        let o = tiny_rendered_run(
            &scene,
            "4",
            &[
                "--frames-every",
                "50",
                "--compositing",
                mode,
                "--out",
                out.to_str().unwrap(),
            ],
            &dir,
        );
        if no_adapter(
            &o,
            "a_tiny_headless_world_render_writes_frames_in_both_compositings",
        ) {
            return;
        }
        assert!(o.status.success(), "{mode}: {}", stderr(&o));
        let summary = read_json(&out.join("summary.json"));
        assert_eq!(summary["rendered"], true);
        assert_eq!(summary["compositing"], mode);
        assert!(summary["adapter"].is_string());
        assert!(summary["gpu_peak_bytes"].as_u64().unwrap() > 0);
        let frames: Vec<_> = std::fs::read_dir(out.join("frames"))
            .unwrap()
            .flatten()
            .collect();
        assert_eq!(frames.len(), 4, "{mode}: frames 0, 50, 100, 150");
        // Late frames show particles: drawn particles are counted once the patch fades in.
        let csv = std::fs::read_to_string(out.join("metrics.csv")).unwrap();
        let drawn = CSV_COLUMNS
            .iter()
            .position(|c| *c == "particles_drawn")
            .unwrap();
        assert!(
            csv.lines()
                .skip(1)
                .any(|l| l.split(',').nth(drawn).unwrap() != "0"),
            "{mode}: no particles drawn"
        );
        // Only the frames written are drawn.
        let render = CSV_COLUMNS.iter().position(|c| *c == "render_ms").unwrap();
        let drawn_frames: Vec<usize> = csv
            .lines()
            .skip(1)
            .enumerate()
            .filter(|(_, l)| l.split(',').nth(render).unwrap().parse::<f64>().unwrap() > 0.0)
            .map(|(i, _)| i)
            .collect();
        assert_eq!(drawn_frames, [0, 50, 100, 150], "{mode}: frames drawn");
    }
    std::fs::remove_dir_all(&dir).ok();
}

/// Granules (live and frozen) of a patch of the scene's `[manager]` size and depth centred on
/// `(x, z)` at scale `s`, as the manager converts it.
fn patch_granules(scene: &Scene, x: f32, z: f32, s: f32) -> usize {
    let hf = scene.build_heightfield().unwrap();
    let spec = PatchSpec {
        center_m: [x, z],
        size_m: scene.manager.settings.pool.patch_size_m,
        particle_scale_m: s,
        depth_m: scene.manager.settings.pool.patch_depth_m,
    };
    to_granules(&hf, &spec, &ToGranulesOptions::default())
        .unwrap()
        .granules()
}

/// The scale a triggered patch at `(x, z)` gets from the scene's camera at time `t`.
fn scale_at(scene: &Scene, x: f32, z: f32, t: f32) -> f32 {
    let hf = scene.build_heightfield().unwrap();
    let frame: CameraPose = frame_terrain(&hf);
    let eye = scene.camera.pose_at(t, frame).eye;
    let p = glam::Vec3::new(x, hf.sample_bilinear(x, z), z);
    scene.manager.trigger.scale_for_distance(eye.distance(p))
}

fn shell_particles(scene: &Scene, object: usize, s: f32) -> usize {
    let o = &scene.objects[object];
    let mesh = TriMesh::load(&o.mesh)
        .unwrap()
        .transformed(o.scale, [0.0; 3]);
    build_shell(&mesh, &ShellOptions::new(s, o.density_kg_m3))
        .unwrap()
        .len()
}

fn within(got: usize, want: usize, tol: f64) -> bool {
    (got as f64 - want as f64).abs() <= tol * want as f64
}

#[test]
fn paper_scenes_have_the_papers_counts() {
    let load = |name: &str| Scene::load(&repo().join("scenes").join(name)).unwrap();

    // Scenario 1: 115,502 granules and a barrel of 6,261 particles.
    let s1 = load("paper-1-stress.toml");
    let o = &s1.objects[0];
    let sc = scale_at(&s1, o.position[0], o.position[2], o.spawn_at_s);
    let g = patch_granules(&s1, o.position[0], o.position[2], sc);
    let barrel = shell_particles(&s1, 0, sc);
    println!("paper-1: scale {sc} m, {g} granules, barrel {barrel} particles");
    assert!(within(g, 115_502, 0.03), "paper-1: {g} granules");
    assert!(
        within(barrel, 6_261, 0.08),
        "paper-1: barrel {barrel} particles"
    );

    // Scenario 2: 202,352 / 54,876 / 25,776 particles, near to far.
    let s2 = load("paper-2-three-scales.toml");
    let want = [202_352, 54_876, 25_776];
    let mut scales = Vec::new();
    for (o, want) in s2.objects.iter().zip(want) {
        let sc = scale_at(&s2, o.position[0], o.position[2], o.spawn_at_s);
        let p = 4 * patch_granules(&s2, o.position[0], o.position[2], sc);
        println!("paper-2: scale {sc} m, {p} particles (paper {want})");
        assert!(
            within(p, want, 0.05),
            "paper-2: {p} particles, paper {want}"
        );
        scales.push(sc);
    }
    assert!(scales[0] < scales[1] && scales[1] < scales[2], "{scales:?}");

    // Scenario 3: ten sims of 55,000 to 75,000 granules at scale 0.33.
    let s3 = load("paper-3-ten-sims.toml");
    let spawns = s3.object_spawns();
    assert_eq!(spawns.len(), 10);
    let mut times: Vec<f32> = spawns.iter().map(|s| s.time_s).collect();
    times.sort_by(f32::total_cmp);
    assert!(
        times.windows(2).all(|w| (w[1] - w[0] - 10.0).abs() < 1e-3),
        "{times:?}"
    );
    for sp in &spawns {
        let sc = scale_at(&s3, sp.position[0], sp.position[2], sp.time_s);
        assert_eq!(sc, 0.33);
        let g = patch_granules(&s3, sp.position[0], sp.position[2], sc);
        println!(
            "paper-3: object {} at {:?}: {g} granules",
            sp.object, sp.position
        );
        assert!((55_000..=75_000).contains(&g), "paper-3: {g} granules");
    }

    // Its variant for the target on a real GPU: the same ten patches, the objects a second
    // apart, so that all ten sims are active at once.
    let s3b = load("paper-3-ten-at-once.toml");
    let mut at_once = s3b.object_spawns();
    at_once.sort_by(|a, b| a.time_s.total_cmp(&b.time_s));
    assert_eq!(at_once.len(), 10);
    assert!(
        at_once
            .windows(2)
            .all(|w| (w[1].time_s - w[0].time_s - 1.0).abs() < 1e-3),
        "{:?}",
        at_once.iter().map(|s| s.time_s).collect::<Vec<_>>()
    );
    let places = |mut v: Vec<[f32; 3]>| {
        v.sort_by(|a, b| a.partial_cmp(b).unwrap());
        v
    };
    assert_eq!(
        places(spawns.iter().map(|s| s.position).collect()),
        places(at_once.iter().map(|s| s.position).collect())
    );
    assert_eq!(
        s3b.manager.trigger.particle_scale_m,
        s3.manager.trigger.particle_scale_m
    );
    assert_eq!(
        s3b.manager.settings.pool.patch_size_m,
        s3.manager.settings.pool.patch_size_m
    );
    assert_eq!(s3b.manager.settings.pool.size, 10);
}

#[test]
fn sigint_stops_a_world_run_with_its_files_whole() {
    let dir = temp_dir("interrupt");
    std::fs::write(dir.join("small.toml"), small_scene("")).unwrap();
    let (out, status, err) = interrupt_run(
        &dir,
        "small.toml",
        &["--shrink", "0.5", "--seconds", "600"],
        "INT",
        3,
    );
    check_interrupted(&out, status, &err);
    assert!(
        out.join("heightfield.npy").is_file(),
        "the heightfield as it stood"
    );
}

#[test]
fn scenes_that_cannot_run_are_refused_before_the_first_frame() {
    let dir = temp_dir("refuse");
    // One triangle: a surface with three open edges, no solid.
    std::fs::write(
        dir.join("triangle.obj"),
        "v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n",
    )
    .unwrap();
    // The terrain spans 0 to 16 m (65 samples at 0.25 m); patches of 3 m.
    for (name, patches, field, says) in [
        (
            "outside",
            "[[patch]]\ncenter = [9999.0, 9999.0]\nsize_m = 3.0\n",
            "patch[0].center",
            "outside the terrain",
        ),
        (
            "edge",
            "[[patch]]\ncenter = [8.0, 8.0]\nsize_m = 3.0\n[[patch]]\ncenter = [15.0, 8.0]\nsize_m = 3.0\n",
            "patch[1].center",
            "outside the terrain",
        ),
        (
            "overlap",
            "[[patch]]\ncenter = [5.0, 5.0]\nsize_m = 3.0\n[[patch]]\ncenter = [7.0, 5.5]\nsize_m = 3.0\n",
            "patch[1].center",
            "overlaps patch[0]",
        ),
        (
            "open-mesh",
            "[[object]]\nmesh = \"triangle.obj\"\nposition = [4.0, 3.0, 4.0]\nspawn_at_s = 0.1\n",
            "object[1].mesh",
            "not closed",
        ),
        (
            "capacity",
            "[[patch]]\ncenter = [8.0, 8.0]\nsize_m = 3.0\nparticle_scale_m = 0.0005\n",
            "patch[0].particle_scale_m",
            "more than this machine's",
        ),
    ] {
        let scene = dir.join(format!("{name}.toml"));
        std::fs::write(&scene, small_scene(patches)).unwrap();
        let out = dir.join(format!("out-{name}"));
        let o = run(
            &[
                "run",
                scene.to_str().unwrap(),
                "--backend",
                "cpu",
                "--no-render",
                "--out",
                out.to_str().unwrap(),
            ],
            &dir,
        );
        let line = one_line_error(&o);
        assert!(
            line.contains(field) && line.contains(says),
            "{name}: {line}"
        );
        assert!(!out.exists(), "{name}: nothing written for a refused scene");
    }
    // Two patches apart, well inside: accepted (the check refuses only what cannot run).
    let scene = dir.join("apart.toml");
    std::fs::write(
        &scene,
        small_scene("[[patch]]\ncenter = [4.0, 4.0]\nsize_m = 3.0\n[[patch]]\ncenter = [12.0, 12.0]\nsize_m = 3.0\n"),
    )
    .unwrap();
    let o = run(
        &[
            "run",
            scene.to_str().unwrap(),
            "--backend",
            "cpu",
            "--no-render",
            "--seconds",
            "0.1",
            "--out",
            dir.join("out-apart").to_str().unwrap(),
        ],
        &dir,
    );
    ok(&o);
}

/// `[run.animation]`: an animated GIF of its stretch of the run, one frame every
/// `every_frames`, scaled to its width, listed in summary.json; no PNG frames drawn besides.
#[test]
fn a_world_run_writes_its_animation() {
    use image::AnimationDecoder;
    let dir = temp_dir("animation");
    let scene = dir.join("anim.toml");
    std::fs::write(
        &scene,
        small_scene(
            "[run.animation]\nfrom_s = 0.5\nto_s = 2.0\nevery_frames = 25\nwidth = 48\ndelay_ms = 50\n",
        ),
    )
    .unwrap();
    let out = dir.join("out");
    let o = tiny_rendered_run(&scene, "3", &["--out", out.to_str().unwrap()], &dir);
    if no_adapter(&o, "a_world_run_writes_its_animation") {
        return;
    }
    assert!(o.status.success(), "{}", stderr(&o));
    let file = std::fs::File::open(out.join("animation.gif")).unwrap();
    let decoder = image::codecs::gif::GifDecoder::new(std::io::BufReader::new(file)).unwrap();
    let frames = decoder.into_frames().collect_frames().unwrap();
    // Frames 25, 50, 75 and 100 end at 0.52, 1.02, 1.52 and 2.02 s: the first three lie in
    // 0.5-2.0 s.
    assert_eq!(frames.len(), 3);
    for f in &frames {
        assert_eq!(f.buffer().dimensions(), (48, 32));
        assert_eq!(f.delay().numer_denom_ms(), (50, 1));
    }
    let summary = read_json(&out.join("summary.json"));
    let files: Vec<&str> = summary["files"]
        .as_array()
        .unwrap()
        .iter()
        .map(|f| f.as_str().unwrap())
        .collect();
    assert!(files.contains(&"animation.gif (3 frames)"), "{files:?}");
    assert!(
        !out.join("frames").exists(),
        "frames_every = 0 writes no PNG"
    );
    // Only the animation's frames are drawn.
    let csv = std::fs::read_to_string(out.join("metrics.csv")).unwrap();
    let render = CSV_COLUMNS.iter().position(|c| *c == "render_ms").unwrap();
    let drawn = csv
        .lines()
        .skip(1)
        .filter(|l| l.split(',').nth(render).unwrap().parse::<f64>().unwrap() > 0.0)
        .count();
    assert_eq!(drawn, 3);
}
