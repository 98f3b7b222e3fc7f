//! Writes the documentation screenshots `docs/clipmap.png` (a generated terrain from a high
//! corner, 1280 x 720, shadows on) and `docs/clipmap-levels.png` (the same with levels tinted).
//! Ignored by default; run with
//! `cargo test -p granterra-gpu --test clipmap_docs -- --ignored`.

use glam::Vec3;
use granterra_core::heightfield::{GeneratorKind, GeneratorSpec, generate};
use granterra_gpu::OffscreenTarget;
use granterra_gpu::camera::Camera;
use granterra_gpu::clipmap::{ClipmapOptions, ClipmapRenderer};
use granterra_gpu::context::gpu_test_context;

#[test]
#[ignore = "writes docs/clipmap*.png; run on demand"]
fn write_documentation_screenshots() {
    let Some(ctx) = gpu_test_context("write_documentation_screenshots") else {
        return;
    };
    let spec = GeneratorSpec {
        kind: GeneratorKind::Dunes,
        size: [1024, 1024],
        seed: 4,
        amplitude_m: 14.0,
        wavelength_m: 90.0,
        direction_deg: 25.0,
        ..GeneratorSpec::default()
    };
    let mut hf = generate(&spec).unwrap();
    let target = OffscreenTarget::new(&ctx, 1280, 720).unwrap();
    let docs = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../docs");
    std::fs::create_dir_all(&docs).unwrap();
    let camera = Camera {
        fov_y_deg: 55.0,
        near: 1.0,
        far: 10_000.0,
        ..Camera::look_at(Vec3::new(-30.0, 130.0, -30.0), Vec3::new(400.0, 0.0, 430.0))
    };
    for (name, tint) in [("clipmap.png", false), ("clipmap-levels.png", true)] {
        let options = ClipmapOptions {
            shadows: true,
            tint_levels: tint,
            sun_direction: [0.8, 0.36, 0.45],
            ..Default::default()
        };
        let mut renderer = ClipmapRenderer::new(&ctx, &hf, &options).unwrap();
        renderer.update(&ctx, &mut hf, &camera, target.aspect());
        let mut encoder = ctx.device.create_command_encoder(&Default::default());
        renderer.render(&mut encoder, &target.color_view, &target.depth_view);
        ctx.queue.submit([encoder.finish()]);
        let img = target.read_rgba(&ctx).unwrap();
        ctx.check().unwrap();
        img.save(docs.join(name)).unwrap();
        eprintln!("wrote docs/{name}: {:?}", renderer.stats());
    }
}
