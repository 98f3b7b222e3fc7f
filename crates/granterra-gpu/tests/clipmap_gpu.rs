//! Clipmap renderer on the GPU (lavapipe in CI): level textures read back after toroidal
//! moves and edits equal the CPU mirror and full rebuilds, frames have no cracks, snapshots
//! match the committed references, and the benchmark runs.

mod clipmap_common;
use clipmap_common as common;

use glam::Vec3;
use granterra_core::heightfield::{Heightfield, Rect};
use granterra_gpu::camera::Camera;
use granterra_gpu::clipmap::bench::{self, BenchTerrain, ClipmapBenchOptions, ShadowSetting};
use granterra_gpu::clipmap::levels::expected_level_texels;
use granterra_gpu::clipmap::{ClipmapOptions, ClipmapRenderer};
use granterra_gpu::context::gpu_test_context;
use granterra_gpu::{GpuContext, GpuError, OffscreenTarget};

fn render(
    ctx: &GpuContext,
    renderer: &mut ClipmapRenderer,
    hf: &mut Heightfield,
    camera: &Camera,
    target: &OffscreenTarget,
) -> image::RgbaImage {
    renderer.update(ctx, hf, camera, target.aspect());
    let mut encoder = ctx.device.create_command_encoder(&Default::default());
    renderer.render(&mut encoder, &target.color_view, &target.depth_view);
    ctx.queue.submit([encoder.finish()]);
    let img = target.read_rgba(ctx).unwrap();
    ctx.check().unwrap();
    img
}

fn assert_levels_match(ctx: &GpuContext, renderer: &ClipmapRenderer, hf: &Heightfield, what: &str) {
    let mirror = renderer.levels_cpu();
    for l in 0..renderer.levels() {
        let gpu = renderer.read_level_texels(ctx, l).unwrap();
        let level = &mirror.levels()[l as usize];
        assert!(
            gpu == level.texels,
            "{what}: level {l} GPU texels differ from the CPU mirror"
        );
        let rebuilt = expected_level_texels(hf, l, level.origin, mirror.tex_size());
        assert!(
            gpu == rebuilt,
            "{what}: level {l} GPU texels differ from a full rebuild"
        );
    }
}

#[test]
fn gpu_level_textures_follow_random_moves_and_edits() {
    let Some(ctx) = gpu_test_context("gpu_level_textures_follow_random_moves_and_edits") else {
        return;
    };
    let mut hf = common::known_terrain(200, 3);
    let options = ClipmapOptions {
        n: 31,
        levels: Some(4),
        ..Default::default()
    };
    let mut renderer = ClipmapRenderer::new(&ctx, &hf, &options).unwrap();
    let mut s = 12345u64;
    let mut next = move || {
        s ^= s << 13;
        s ^= s >> 7;
        s ^= s << 17;
        (s >> 11) as f32 / (1u64 << 53) as f32
    };
    let mut eye = Vec3::new(50.0, 40.0, 60.0);
    let mut incremental = 0;
    for step in 0..40 {
        eye += if step % 9 == 4 {
            Vec3::new(next() * 400.0 - 200.0, 0.0, next() * 400.0 - 200.0)
        } else {
            Vec3::new(next() * 10.0 - 5.0, 0.0, next() * 10.0 - 5.0)
        };
        if step % 4 == 1 {
            // An edit that also touches the heightfield's edge on some steps.
            let x0 = if step % 8 == 1 {
                0
            } else {
                (next() * 150.0) as usize
            };
            let z0 = (next() * 150.0) as usize;
            let rect = Rect {
                x0,
                z0,
                w: 1 + (next() * 30.0) as usize,
                h: 1 + (next() * 30.0) as usize,
            };
            let heights = vec![60.0 + step as f32; rect.w * rect.h];
            hf.write_region(rect, &heights).unwrap();
        }
        let camera = Camera::look_at(eye, eye + Vec3::new(1.0, -0.5, 1.0));
        let stats = renderer.update(&ctx, &mut hf, &camera, 1.0);
        let full = 4 * renderer.levels() as u64 * 32 * 32;
        if stats.bytes_uploaded > 0 && stats.bytes_uploaded < full / 2 {
            incremental += 1;
        }
        if step % 5 == 0 || step == 39 {
            assert_levels_match(&ctx, &renderer, &hf, &format!("step {step}"));
        }
    }
    assert!(incremental > 10, "few incremental uploads: {incremental}");
    ctx.check().unwrap();
}

#[test]
fn an_edit_uploads_only_the_touched_texels() {
    let Some(ctx) = gpu_test_context("an_edit_uploads_only_the_touched_texels") else {
        return;
    };
    let mut hf = common::known_terrain(129, 8);
    let options = ClipmapOptions {
        n: 31,
        levels: Some(3),
        ..Default::default()
    };
    let mut renderer = ClipmapRenderer::new(&ctx, &hf, &options).unwrap();
    let camera = Camera::look_at(Vec3::new(64.0, 50.0, 64.0), Vec3::new(80.0, 0.0, 80.0));
    renderer.update(&ctx, &mut hf, &camera, 1.0);
    let before: Vec<Vec<f32>> = (0..3)
        .map(|l| renderer.read_level_texels(&ctx, l).unwrap())
        .collect();
    // Samples 60..68 x 62..66: level 0 holds 8 x 4 of them, level 1 the even ones (4 x 2),
    // level 2 the multiples of four (2 x 1).
    let rect = Rect {
        x0: 60,
        z0: 62,
        w: 8,
        h: 4,
    };
    hf.write_region(rect, &[99.0; 32]).unwrap();
    let stats = renderer.update(&ctx, &mut hf, &camera, 1.0);
    assert_eq!(stats.dirty_rects, 1);
    assert_eq!(stats.levels_moved, 0);
    assert_eq!(stats.bytes_uploaded, 4 * (32 + 8 + 2));
    for l in 0..3u32 {
        let after = renderer.read_level_texels(&ctx, l).unwrap();
        let changed = before[l as usize]
            .iter()
            .zip(&after)
            .filter(|(a, b)| a != b)
            .count();
        assert_eq!(changed, [32, 8, 2][l as usize], "level {l}");
        assert!(after.iter().filter(|&&h| h == 99.0).count() == changed);
    }
    assert_levels_match(&ctx, &renderer, &hf, "after the edit");
}

/// A view that sees only terrain (steeply down, inside the heightfield) across the
/// transitions of three levels: any pixel left at the clear colour is a crack.
#[test]
fn frames_have_no_cracks_between_levels() {
    let Some(ctx) = gpu_test_context("frames_have_no_cracks_between_levels") else {
        return;
    };
    let mut hf = common::known_terrain(257, 21);
    let target = OffscreenTarget::new(&ctx, 192, 160).unwrap();
    let options = ClipmapOptions {
        n: 31,
        active_height_factor: 0.0,
        fog_density: 0.0,
        sky_color: [1.0, 0.0, 1.0],
        ..Default::default()
    };
    let mut renderer = ClipmapRenderer::new(&ctx, &hf, &options).unwrap();
    for (i, (eye, dir)) in [
        (Vec3::new(128.0, 70.0, 40.0), Vec3::new(0.0, -1.0, 0.9)),
        (Vec3::new(131.3, 60.0, 127.7), Vec3::new(0.6, -1.0, -0.4)),
        (Vec3::new(77.7, 75.0, 190.2), Vec3::new(0.5, -1.0, -0.7)),
    ]
    .into_iter()
    .enumerate()
    {
        let camera = Camera {
            fov_y_deg: 50.0,
            ..Camera::look_at(eye, eye + dir)
        };
        let img = render(&ctx, &mut renderer, &mut hf, &camera, &target);
        let stats = renderer.stats();
        assert!(stats.finest_drawn_level == 0 && stats.levels >= 4);
        let holes = img
            .pixels()
            .filter(|p| p[0] == 255 && p[1] == 0 && p[2] == 255)
            .count();
        assert_eq!(
            holes, 0,
            "view {i}: {holes} pixels show the clear colour through the terrain"
        );
    }
}

#[test]
fn terrain_snapshot_matches_the_reference() {
    let Some(ctx) = gpu_test_context("terrain_snapshot_matches_the_reference") else {
        return;
    };
    let mut hf = common::known_terrain(257, 7);
    let target = OffscreenTarget::new(&ctx, 256, 160).unwrap();
    let options = ClipmapOptions {
        n: 63,
        shadows: true,
        shadow_map_size: 512,
        ..Default::default()
    };
    let mut renderer = ClipmapRenderer::new(&ctx, &hf, &options).unwrap();
    let camera = Camera::look_at(
        Vec3::new(-25.0, 110.0, -25.0),
        Vec3::new(140.0, 10.0, 140.0),
    );
    let img = render(&ctx, &mut renderer, &mut hf, &camera, &target);
    common::assert_matches_reference("clipmap_terrain", &img, 3.0, 0.01);
}

#[test]
fn level_tint_snapshot_matches_the_reference() {
    let Some(ctx) = gpu_test_context("level_tint_snapshot_matches_the_reference") else {
        return;
    };
    let mut hf = common::known_terrain(257, 7);
    let target = OffscreenTarget::new(&ctx, 256, 160).unwrap();
    let options = ClipmapOptions {
        n: 31,
        tint_levels: true,
        active_height_factor: 0.0,
        ..Default::default()
    };
    let mut renderer = ClipmapRenderer::new(&ctx, &hf, &options).unwrap();
    let camera = Camera::look_at(Vec3::new(60.0, 45.0, 60.0), Vec3::new(150.0, 0.0, 150.0));
    let img = render(&ctx, &mut renderer, &mut hf, &camera, &target);
    common::assert_matches_reference("clipmap_levels", &img, 3.0, 0.01);
}

#[test]
fn bad_sizes_and_options_are_typed_errors() {
    let Some(ctx) = gpu_test_context("bad_sizes_and_options_are_typed_errors") else {
        return;
    };
    assert!(matches!(
        OffscreenTarget::new(&ctx, 0, 10),
        Err(GpuError::InvalidSize { .. })
    ));
    assert!(matches!(
        OffscreenTarget::new(&ctx, 10, 100_000),
        Err(GpuError::InvalidSize { .. })
    ));
    let hf = common::known_terrain(65, 1);
    let bad = ClipmapOptions {
        n: 64,
        ..Default::default()
    };
    let e = ClipmapRenderer::new(&ctx, &hf, &bad).unwrap_err();
    assert!(
        matches!(
            e,
            GpuError::InvalidOption {
                field: "ClipmapOptions::n",
                ..
            }
        ),
        "{e}"
    );
    let renderer = ClipmapRenderer::new(
        &ctx,
        &hf,
        &ClipmapOptions {
            n: 15,
            ..Default::default()
        },
    )
    .unwrap();
    assert!(renderer.read_level_texels(&ctx, 99).is_err());
}

#[test]
fn benchmark_runs_and_reports_every_setting() {
    let Some(ctx) = gpu_test_context("benchmark_runs_and_reports_every_setting") else {
        return;
    };
    let terrains: Vec<BenchTerrain> = bench::paper_terrains()
        .into_iter()
        .take(2)
        .map(|mut t| {
            t.spec.size = [129, 129];
            t
        })
        .collect();
    let options = ClipmapBenchOptions {
        width: 160,
        height: 90,
        runs: 2,
        frames_per_run: 2,
        warmup_frames: 1,
        shadows: ShadowSetting::Both,
        terrains,
        clipmap: ClipmapOptions {
            n: 31,
            shadow_map_size: 256,
            ..Default::default()
        },
    };
    let mut lines = 0;
    let report = bench::run(&ctx, &options, |_| lines += 1).unwrap();
    assert_eq!(report.results.len(), 4);
    assert_eq!(lines, 4);
    assert_eq!(report.adapter, ctx.adapter_name());
    for r in &report.results {
        assert_eq!(r.fps_runs.len(), 2);
        assert!(r.fps_mean > 0.0 && r.fps_std >= 0.0);
        assert!(r.triangles_per_frame > 0);
        assert!(r.gpu_bytes > 0);
    }
    assert!(report.results.iter().any(|r| r.shadows) && report.results.iter().any(|r| !r.shadows));
    // The report serialises (the CLI prints it with --json).
    let json = serde_json::to_string(&report).unwrap();
    assert!(json.contains("fps_mean"));
}
