//! The `granterra` binary end to end: bad input ends in one line on stderr and a non-zero exit
//! (never a panic); a CPU simulation run and a short headless run write their files.

use std::path::PathBuf;
use std::process::Output;

use granterra_gpu::context::gpu_test_context;

mod common;
use common::*;

/// A fresh folder for one test.
fn temp_dir(name: &str) -> PathBuf {
    fresh_dir("cli", name)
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

const TINY_TERRAIN: &str = "[terrain.generate]\nkind = \"dunes\"\nsize = [65, 65]\nseed = 3\n";

const BLOCK_SCENE: &str = "[[block]]\nshape = \"cylinder\"\ncenter = [0.5, 0.5]\nradius_m = 0.1\n\
height_m = 0.1\nparticle_scale_m = 0.02\n[run]\nseconds = 0.2\n";

#[test]
fn unknown_scene_field_is_one_line_naming_file_and_field() {
    let dir = temp_dir("unknown");
    std::fs::write(
        dir.join("bad.toml"),
        "[terrain]\ncell_size_m = 1.0\nhieght = 2\n",
    )
    .unwrap();
    let line = one_line_error(&run(&["run", "bad.toml", "--no-render"], &dir));
    assert!(line.contains("bad.toml"), "{line}");
    assert!(
        line.contains("unknown field `hieght` in [terrain] (line 3)"),
        "{line}"
    );
}

#[test]
fn wrong_type_and_nan_are_one_line_naming_the_field() {
    let dir = temp_dir("types");
    std::fs::write(dir.join("a.toml"), "[run]\nseconds = \"long\"\n").unwrap();
    let line = one_line_error(&run(&["run", "a.toml"], &dir));
    assert!(line.contains("a.toml: run.seconds: invalid type"), "{line}");
    std::fs::write(dir.join("b.toml"), "[camera]\nfov_deg = nan\n").unwrap();
    let line = one_line_error(&run(&["view", "b.toml"], &dir));
    assert!(line.contains("b.toml: camera.fov_deg: NaN"), "{line}");
}

#[test]
fn missing_scene_file_is_one_line() {
    let dir = temp_dir("missing-scene");
    let line = one_line_error(&run(&["run", "nowhere.toml"], &dir));
    assert!(
        line.contains("nowhere.toml: cannot read the scene"),
        "{line}"
    );
}

#[test]
fn missing_heightmap_is_one_line() {
    let dir = temp_dir("missing-map");
    std::fs::write(
        dir.join("s.toml"),
        "[terrain]\nheightmap = \"maps/none.png\"\n",
    )
    .unwrap();
    let line = one_line_error(&run(&["run", "s.toml", "--no-render"], &dir));
    assert!(line.contains("terrain.heightmap: file not found"), "{line}");
    assert!(line.contains("none.png"), "{line}");
}

#[test]
fn corrupt_and_truncated_png_heightmaps_are_one_line() {
    let dir = temp_dir("corrupt");
    std::fs::write(
        dir.join("junk.png"),
        b"\x89PNG\r\n\x1a\n\0\0\0\rIHDR garbage",
    )
    .unwrap();
    // A valid 16-bit PNG cut in half.
    let img = image::ImageBuffer::<image::Luma<u16>, _>::from_fn(64, 64, |x, z| {
        image::Luma([(x * 1000 + z) as u16])
    });
    let full = dir.join("full.png");
    img.save(&full).unwrap();
    let bytes = std::fs::read(&full).unwrap();
    std::fs::write(dir.join("cut.png"), &bytes[..bytes.len() / 2]).unwrap();
    for map in ["junk.png", "cut.png"] {
        let scene = format!("{map}.toml");
        std::fs::write(
            dir.join(&scene),
            format!("[terrain]\nheightmap = \"{map}\"\n"),
        )
        .unwrap();
        let before = std::fs::read(dir.join(map)).unwrap();
        let line = one_line_error(&run(&["run", &scene, "--no-render"], &dir));
        assert!(line.contains("terrain.heightmap"), "{line}");
        assert!(line.contains(map), "{line}");
        assert_eq!(
            std::fs::read(dir.join(map)).unwrap(),
            before,
            "the input was written"
        );
    }
}

#[test]
fn usage_errors_exit_with_2() {
    let dir = temp_dir("usage");
    let o = run(&["run", "x.toml", "--frobnicate"], &dir);
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
    let o = run(&["run", "x.toml", "--width", "64"], &dir);
    assert_eq!(
        o.status.code(),
        Some(2),
        "--width needs --height: {}",
        stderr(&o)
    );
}

#[test]
fn bad_flag_values_are_one_line() {
    let dir = temp_dir("flags");
    std::fs::write(dir.join("s.toml"), TINY_TERRAIN).unwrap();
    let line = one_line_error(&run(
        &["run", "s.toml", "--no-render", "--seconds=-1"],
        &dir,
    ));
    assert!(line.contains("--seconds"), "{line}");
}

#[test]
fn a_foreign_output_folder_is_never_written() {
    let dir = temp_dir("foreign");
    std::fs::write(dir.join("b.toml"), BLOCK_SCENE).unwrap();
    std::fs::create_dir_all(dir.join("mine")).unwrap();
    std::fs::write(dir.join("mine/metrics.csv"), "my data").unwrap();
    let line = one_line_error(&run(
        &[
            "run",
            "b.toml",
            "--backend",
            "cpu",
            "--no-render",
            "--out",
            "mine",
        ],
        &dir,
    ));
    assert!(line.contains("not written by granterra"), "{line}");
    assert_eq!(
        std::fs::read_to_string(dir.join("mine/metrics.csv")).unwrap(),
        "my data"
    );
    // Nor a folder holding the scene itself.
    let line = one_line_error(&run(
        &[
            "run",
            "b.toml",
            "--backend",
            "cpu",
            "--no-render",
            "--out",
            ".",
        ],
        &dir,
    ));
    assert!(
        line.contains("not written by granterra") || line.contains("inside"),
        "{line}"
    );
}

#[test]
fn cpu_run_without_rendering_writes_the_simulation_files() {
    let dir = temp_dir("cpu");
    std::fs::write(dir.join("lab.toml"), BLOCK_SCENE).unwrap();
    let scene_before = std::fs::read(dir.join("lab.toml")).unwrap();
    let o = run(
        &["run", "lab.toml", "--backend", "cpu", "--no-render"],
        &dir,
    );
    assert!(o.status.success(), "{}", stderr(&o));
    let stdout = String::from_utf8_lossy(&o.stdout);
    assert!(
        stdout.contains("out/lab"),
        "says where the output went: {stdout}"
    );
    let out = dir.join("out/lab");

    let csv = std::fs::read_to_string(out.join("metrics.csv")).unwrap();
    let mut lines = csv.lines();
    let header: Vec<&str> = lines.next().unwrap().split(',').collect();
    for col in [
        "frame",
        "sim_time_s",
        "frame_ms",
        "update_ms",
        "render_ms",
        "convert_ms",
        "upload_bytes",
        "patches_active",
        "patches_resting",
        "particles_active",
        "particles_drawn",
        "rss_bytes",
        "gpu_bytes",
    ] {
        assert!(header.contains(&col), "metrics.csv lacks {col}: {header:?}");
    }
    let rows: Vec<Vec<&str>> = lines.map(|l| l.split(',').collect()).collect();
    assert_eq!(rows.len(), 10, "0.2 s is 10 frames of 20 ms");
    let col = |name: &str| header.iter().position(|h| *h == name).unwrap();
    let last_t: f64 = rows[9][col("sim_time_s")].parse().unwrap();
    assert!((last_t - 0.2).abs() < 1e-6, "{last_t}");
    let active: u64 = rows[0][col("particles_active")].parse().unwrap();
    assert!(active > 0, "the first frame steps particles");
    assert!(rows.iter().all(|r| r[col("render_ms")] == "0.0000"));
    assert!(rows.iter().all(|r| r.len() == header.len()));

    let summary: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("summary.json")).unwrap()).unwrap();
    assert_eq!(summary["frames"], 10);
    assert_eq!(summary["backend"], "cpu");
    assert!(summary["adapter"].is_null(), "no adapter without rendering");
    assert!(summary["stutter_ratio"].is_null(), "no conversion happened");
    assert!(summary["frame_ms"]["median"].as_f64().unwrap() > 0.0);
    assert!(
        summary["frame_ms"]["p99"].as_f64().unwrap()
            >= summary["frame_ms"]["median"].as_f64().unwrap()
    );

    let events = std::fs::read_to_string(out.join("events.jsonl")).unwrap();
    let events: Vec<serde_json::Value> = events
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    assert!(events.len() >= 2);
    assert_eq!(events[0]["kind"], "run_started");
    assert_eq!(events.last().unwrap()["kind"], "run_finished");
    assert!(
        events
            .iter()
            .all(|e| e["time_s"].is_number() && e.get("patch").is_some())
    );

    let ply = std::fs::read_to_string(out.join("particles_0.ply")).unwrap();
    assert!(ply.starts_with("ply\n"));
    let n: usize = ply
        .lines()
        .find_map(|l| l.strip_prefix("element vertex "))
        .unwrap()
        .parse()
        .unwrap();
    assert_eq!(n as u64 % 4, 0, "whole granules of four particles");
    assert!(n > 0);
    assert_eq!(
        ply.lines()
            .skip_while(|l| *l != "end_header")
            .skip(1)
            .count(),
        n
    );
    assert!(out.join("heightfield.npy").is_file() && out.join("heightfield.json").is_file());
    assert!(out.join("plots/frame_rate.png").is_file());
    assert_eq!(std::fs::read(dir.join("lab.toml")).unwrap(), scene_before);

    // A second run into the same folder is allowed: it is granterra's own.
    let o = run(
        &[
            "run",
            "lab.toml",
            "--backend",
            "cpu",
            "--no-render",
            "--seconds",
            "0.04",
        ],
        &dir,
    );
    assert!(o.status.success(), "{}", stderr(&o));
    let csv = std::fs::read_to_string(out.join("metrics.csv")).unwrap();
    assert_eq!(csv.lines().count(), 3, "header and two frames");
}

#[test]
fn headless_run_writes_frames_metrics_and_plots() {
    let dir = temp_dir("headless");
    std::fs::write(dir.join("t.toml"), TINY_TERRAIN).unwrap();
    let o = run(
        &[
            "run",
            "t.toml",
            "--headless",
            "--seconds",
            "0.2",
            "--width",
            "64",
            "--height",
            "48",
            "--frames-every",
            "5",
            "--out",
            "o",
        ],
        &dir,
    );
    if no_adapter(&o, "headless_run_writes_frames_metrics_and_plots") {
        return;
    }
    assert!(o.status.success(), "{}", stderr(&o));
    let out = dir.join("o");
    let mut frames: Vec<String> = std::fs::read_dir(out.join("frames"))
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    frames.sort();
    assert_eq!(frames, ["frame_00000.png", "frame_00005.png"]);
    let img = image::open(out.join("frames/frame_00005.png"))
        .unwrap()
        .to_rgba8();
    assert_eq!(img.dimensions(), (64, 48));
    let first = img.get_pixel(0, 0);
    assert!(
        img.pixels().any(|p| p != first),
        "the frame is not one flat colour"
    );

    let csv = std::fs::read_to_string(out.join("metrics.csv")).unwrap();
    let header: Vec<&str> = csv.lines().next().unwrap().split(',').collect();
    let tri = header.iter().position(|h| *h == "triangles").unwrap();
    let render = header.iter().position(|h| *h == "render_ms").unwrap();
    let rows: Vec<Vec<&str>> = csv
        .lines()
        .skip(1)
        .map(|l| l.split(',').collect())
        .collect();
    assert_eq!(rows.len(), 10);
    assert!(rows.iter().all(|r| r[tri].parse::<u64>().unwrap() > 0));
    assert!(rows.iter().all(|r| r[render].parse::<f64>().unwrap() > 0.0));
    let summary: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("summary.json")).unwrap()).unwrap();
    assert!(summary["adapter"].is_string());
    assert_eq!(summary["rendered"], true);
    for p in [
        "plots/frame_rate.png",
        "plots/update_vs_render.png",
        "heightfield.npy",
    ] {
        assert!(out.join(p).is_file(), "{p}");
    }
    let meta: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("heightfield.json")).unwrap())
            .unwrap();
    assert_eq!(meta["width"], 65);
    assert_eq!(meta["cell_size_m"], 1.0);
}

#[test]
fn demo_without_a_display_runs_headless_and_says_so() {
    let dir = temp_dir("demo");
    let o = run(
        &[
            "demo",
            "--seconds",
            "0.06",
            "--width",
            "48",
            "--height",
            "32",
            "--frames-every",
            "1",
        ],
        &dir,
    );
    if no_adapter(&o, "demo_without_a_display_runs_headless_and_says_so") {
        return;
    }
    assert!(o.status.success(), "{}", stderr(&o));
    let stdout = String::from_utf8_lossy(&o.stdout);
    assert!(stdout.contains("no display found"), "{stdout}");
    assert!(stdout.contains("out/demo"), "{stdout}");
    assert_eq!(
        std::fs::read_dir(dir.join("out/demo/frames"))
            .unwrap()
            .count(),
        3
    );
    // Where no hardware GPU steps the patches (lavapipe here, or --backend cpu) the demo runs
    // a tenth of its particles, and says so; --shrink overrides it.
    let summary = |o: &str| -> serde_json::Value {
        serde_json::from_str(&std::fs::read_to_string(dir.join(o).join("summary.json")).unwrap())
            .unwrap()
    };
    let software = gpu_test_context("demo").is_some_and(|c| c.is_software());
    if software {
        assert!(stdout.contains("runs 0.1 of its particles"), "{stdout}");
        let got = summary("out/demo")["shrink"].as_f64().unwrap();
        assert!((got - 0.1).abs() < 1e-6, "shrink {got}");
    }
    for (shrink, expected) in [(None, 0.1), (Some("0.5"), 0.5)] {
        let mut args = vec![
            "demo",
            "--backend",
            "cpu",
            "--no-render",
            "--seconds",
            "0.04",
        ];
        args.extend(["--out", "cpu"]);
        if let Some(s) = shrink {
            args.extend(["--shrink", s]);
        }
        let o = run(&args, &dir);
        assert!(o.status.success(), "{}", stderr(&o));
        let says = String::from_utf8_lossy(&o.stdout).contains("of its particles");
        assert_eq!(says, shrink.is_none(), "{shrink:?}");
        let got = summary("cpu")["shrink"].as_f64().unwrap();
        assert!((got - expected).abs() < 1e-6, "{shrink:?}: shrink {got}");
        std::fs::remove_dir_all(dir.join("cpu")).unwrap();
    }
}

/// The demo's whole run (its 90 s, on the CPU at the demo's tenth, without drawing): every
/// drop gets a patch of its own, none is refused for overlapping another, and the patches
/// revert.
#[test]
fn every_drop_of_the_demo_gets_its_own_patch() {
    let dir = temp_dir("demo-drops");
    let o = run(
        &["demo", "--backend", "cpu", "--no-render", "--out", "drops"],
        &dir,
    );
    assert!(o.status.success(), "{}", stderr(&o));
    let events: Vec<serde_json::Value> = std::fs::read_to_string(dir.join("drops/events.jsonl"))
        .unwrap()
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    let count = |kind: &str| events.iter().filter(|e| e["kind"] == kind).count();
    let refused: Vec<_> = events
        .iter()
        .filter(|e| e["kind"] == "patch_refused")
        .collect();
    println!(
        "{} objects, {} entered a patch, {} patches spliced back, refusals {refused:?}",
        count("object_spawned"),
        count("object_entered_patch"),
        count("patch_spliced")
    );
    assert!(refused.is_empty(), "refused: {refused:?}");
    // Every drop of the scene fell and entered a patch, and patches were spliced back.
    let scene = granterra_core::scene::Scene::parse(
        include_str!("../src/default_scene.toml"),
        std::path::Path::new("demo.toml"),
        &std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../assets/models"),
    )
    .unwrap();
    assert_eq!(count("object_spawned"), scene.object_spawns().len());
    assert!(count("object_entered_patch") >= count("object_spawned"));
    assert!(count("patch_spliced") > 0);
}

#[test]
fn dem_bench_prints_json() {
    let dir = temp_dir("bench");
    let o = run(
        &[
            "bench",
            "dem",
            "--granules",
            "40",
            "--steps",
            "20",
            "--json",
        ],
        &dir,
    );
    assert!(o.status.success(), "{}", stderr(&o));
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert!(v["particle_steps_per_s"].as_f64().unwrap() > 0.0);
    assert_eq!(v["steps"], 20);
}

#[test]
fn gpu_dem_bench_prints_json_with_the_adapter() {
    let dir = temp_dir("bench-gpu");
    let o = run(
        &[
            "bench",
            "dem",
            "--backend",
            "gpu",
            "--granules",
            "40",
            "--steps",
            "20",
            "--json",
        ],
        &dir,
    );
    if no_adapter(&o, "gpu_dem_bench_prints_json_with_the_adapter") {
        return;
    }
    assert!(o.status.success(), "{}", stderr(&o));
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert!(!v["adapter"].as_str().unwrap().is_empty());
    assert!(v["particle_steps_per_s"].as_f64().unwrap() > 0.0);
    assert_eq!(v["steps"], 20);
    let granules = v["granules"].as_u64().unwrap();
    assert!(granules >= 20, "a bed of about 40 granules, got {granules}");
    assert_eq!(v["particles"].as_u64().unwrap(), 4 * granules);
}

/// A channel collapse small enough for the suite: about 70 granules behind a gate 6
/// diameters from the back wall, lifted at 2 m/s.
const CHANNEL_SCENE: &str = "[experiment]\nkind = \"channel-collapse\"\ncolumn_d = 6.0\n\
fill_height_d = 6.0\nchannel_width_d = 6.0\nlift_speed_m_s = 2.0\nmax_flow_s = 4.0\n[run]\nseed = 3\n";

#[test]
fn an_experiment_run_writes_its_measurements_and_plot() {
    let dir = temp_dir("experiment");
    std::fs::write(dir.join("channel.toml"), CHANNEL_SCENE).unwrap();
    let o = run(
        &["run", "channel.toml", "--backend", "cpu", "--no-render"],
        &dir,
    );
    let said = ok(&o);
    assert!(said.contains("channel-collapse"), "{said}");
    assert!(said.contains("out/channel"), "{said}");
    let out = dir.join("out/channel");
    let e: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("experiment.json")).unwrap())
            .unwrap();
    assert_eq!(e["kind"], "channel-collapse");
    assert_eq!(e["seed"], 3);
    assert_eq!(e["history_overflow"], 0);
    let col = &e["column"];
    let (h, r) = (
        col["height_m"].as_f64().unwrap(),
        col["size_m"].as_f64().unwrap(),
    );
    assert!(
        (r - 0.3).abs() < 1e-6,
        "the column is 6 diameters of 5 cm long: {r}"
    );
    assert!(h > 0.15 && h < 0.6, "settled height {h}");
    assert!((col["aspect_ratio"].as_f64().unwrap() - h / r).abs() < 1e-5);
    let dep = &e["deposit"];
    let runout = dep["runout_m"].as_f64().unwrap();
    assert!(
        runout > r,
        "the column spread past its gate: runout {runout}, gate at {r}"
    );
    assert!(
        dep["final_height_m"].as_f64().unwrap() < h + 0.05,
        "the deposit is not taller than its column"
    );
    assert!(dep["normalised_runout"].as_f64().unwrap() > 0.0);
    assert!(dep["fit_runout"].as_f64().unwrap() > 0.0);
    let energy = e["energy"].as_array().unwrap();
    assert!(energy.len() > 10, "energy every frame from the release on");
    let first = energy[0]["potential"].as_f64().unwrap();
    let last = energy.last().unwrap()["potential"].as_f64().unwrap();
    assert!(
        last < first,
        "the collapse releases energy: {first} -> {last}"
    );
    assert!(e["profile"].as_array().unwrap().len() > 6);

    // The plot, the particles and the files every run writes.
    let png = image::open(out.join("plots/experiment.png")).unwrap();
    assert_eq!((png.width(), png.height()), (1400, 520));
    assert!(out.join("particles_0.ply").is_file());
    let summary: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("summary.json")).unwrap()).unwrap();
    let files: Vec<&str> = summary["files"]
        .as_array()
        .unwrap()
        .iter()
        .filter_map(|f| f.as_str())
        .collect();
    for f in [
        "experiment.json",
        "plots/experiment.png",
        "particles_0.ply",
        "metrics.csv",
    ] {
        assert!(files.contains(&f), "summary.json lists {f}: {files:?}");
    }
    let csv = std::fs::read_to_string(out.join("metrics.csv")).unwrap();
    assert_eq!(
        csv.lines().count() as u64 - 1,
        e["frames"].as_u64().unwrap(),
        "one metrics row a frame"
    );
    let events = std::fs::read_to_string(out.join("events.jsonl")).unwrap();
    let phases: Vec<String> = events
        .lines()
        .map(|l| serde_json::from_str::<serde_json::Value>(l).unwrap())
        .filter(|v| v["kind"] == "experiment_phase")
        .map(|v| v["phase"].as_str().unwrap().to_owned())
        .collect();
    assert_eq!(phases, ["fill", "settle", "lift", "flow"]);

    // The GPU backend is refused in one line.
    let o = run(
        &[
            "run",
            "channel.toml",
            "--backend",
            "gpu",
            "--no-render",
            "--out",
            "gpu",
        ],
        &dir,
    );
    let line = one_line_error(&o);
    assert!(line.contains("--backend cpu"), "{line}");
    assert!(
        !dir.join("gpu").exists(),
        "nothing written for a refused run"
    );
}

#[test]
fn sigint_and_sigterm_stop_a_run_with_its_files_whole() {
    // A laboratory run of blocks that would take 10 minutes of simulated time.
    let dir = temp_dir("interrupt-block");
    let scene = BLOCK_SCENE.replace("seconds = 0.2", "seconds = 600.0");
    std::fs::write(dir.join("lab.toml"), scene).unwrap();
    let (out, status, err) = interrupt_run(&dir, "lab.toml", &[], "INT", 3);
    check_interrupted(&out, status, &err);
    // An experiment, stopped by SIGTERM while it rains its column in: no experiment.json.
    let dir = temp_dir("interrupt-experiment");
    let scene = CHANNEL_SCENE.replace("fill_height_d = 6.0", "fill_height_d = 60.0");
    std::fs::write(dir.join("channel.toml"), scene).unwrap();
    let (out, status, err) = interrupt_run(&dir, "channel.toml", &[], "TERM", 3);
    check_interrupted(&out, status, &err);
    assert!(
        !out.join("experiment.json").exists(),
        "no measurements of an unfinished run"
    );
}
