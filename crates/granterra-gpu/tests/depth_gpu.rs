//! The GPU depth render against its CPU reference (`granterra_core::convert::depth_render`):
//! the heights agree within 0.02 particle diameters RMS, and so do the heightfields spliced
//! from them. Skips with a notice where no adapter exists (unless GRANTERRA_REQUIRE_GPU=1).

use glam::{Quat, Vec3};
use granterra_core::convert::{
    PatchSpec, ToGranulesOptions, ToHeightfieldOptions, camera_for_patch, depth_render,
    splice_depth, to_granules,
};
use granterra_core::granular::state::granule_offsets;
use granterra_core::heightfield::Heightfield;
use granterra_gpu::context::gpu_test_context;
use granterra_gpu::depth::GpuDepthRenderer;

const S: f32 = 0.25;

/// A gently rolling 20 m terrain and the particles of a converted 10 m patch on it.
fn scene() -> (Heightfield, PatchSpec, Vec<Vec3>) {
    let n = 21;
    let mut data = Vec::new();
    for z in 0..n {
        for x in 0..n {
            data.push(3.0 + 0.3 * (x as f32 / 3.0).sin() + 0.2 * (z as f32 / 4.0).cos());
        }
    }
    let hf = Heightfield::from_vec(n, n, 1.0, data).unwrap();
    let spec = PatchSpec {
        center_m: [10.0, 10.0],
        size_m: 40.0 * S,
        particle_scale_m: S,
        depth_m: 4.0 * S,
    };
    let patch = to_granules(&hf, &spec, &ToGranulesOptions::default()).unwrap();
    let positions = patch
        .records()
        .flat_map(|r| {
            let (p, q) = (Vec3::from(r.position), Quat::from_array(r.orientation));
            granule_offsets().map(|o| patch.frame.to_world(p + q * o))
        })
        .collect();
    (hf, spec, positions)
}

#[test]
fn gpu_depth_render_matches_the_cpu_rasteriser() {
    let Some(ctx) = gpu_test_context("gpu_depth_render_matches_the_cpu_rasteriser") else {
        return;
    };
    let (hf, spec, positions) = scene();
    let r = 0.5 * S;
    let cam = camera_for_patch(&hf, &spec, &positions, r).unwrap();
    let (w, h) = (1024, 1024);
    let cpu = depth_render(&positions, r, &cam, w, h).unwrap();
    let renderer = GpuDepthRenderer::new(&ctx);
    let gpu = renderer
        .render(&ctx, &positions, r, &cam, w, h)
        .unwrap()
        .wait(&ctx)
        .unwrap();
    assert_eq!(
        (gpu.width, gpu.height, gpu.depth.len()),
        (w, h, cpu.depth.len())
    );
    let (mut n, mut sum2, mut mismatch) = (0usize, 0.0f64, 0usize);
    for j in 0..h {
        for i in 0..w {
            match (cpu.height_at(i, j), gpu.height_at(i, j)) {
                (Some(a), Some(b)) => {
                    let d = f64::from((a - b) / S);
                    sum2 += d * d;
                    n += 1;
                }
                (None, None) => {}
                _ => mismatch += 1,
            }
        }
    }
    let rms = (sum2 / n as f64).sqrt();
    println!(
        "{}: {n} pixels covered by both, RMS {rms:.5} diameters, {mismatch} covered by one only",
        ctx.adapter_name()
    );
    assert!(n > (w * h) as usize / 2, "{n} pixels covered");
    assert!(rms <= 0.02, "RMS {rms} diameters");
    assert!(
        mismatch * 200 < n,
        "{mismatch} pixels covered by one render only"
    );
    // The heightfields spliced from the two agree as well.
    let opts = ToHeightfieldOptions::default();
    let (mut a, mut b) = (hf.clone(), hf.clone());
    let ra = splice_depth(&mut a, &spec, &cpu, &opts).unwrap();
    splice_depth(&mut b, &spec, &gpu, &opts).unwrap();
    let mut s2 = 0.0f64;
    let mut k = 0usize;
    for z in ra.blended.z0..ra.blended.z1() {
        for x in ra.blended.x0..ra.blended.x1() {
            let d = f64::from((a.get(x, z) - b.get(x, z)) / S);
            s2 += d * d;
            k += 1;
        }
    }
    let hrms = (s2 / k as f64).sqrt();
    println!("spliced heightfields: RMS {hrms:.5} diameters over {k} samples");
    assert!(hrms <= 0.02, "spliced RMS {hrms} diameters");
}

#[test]
fn gpu_depth_read_back_is_polled_without_blocking() {
    let Some(ctx) = gpu_test_context("gpu_depth_read_back_is_polled_without_blocking") else {
        return;
    };
    let (hf, spec, positions) = scene();
    let cam = camera_for_patch(&hf, &spec, &positions, 0.5 * S).unwrap();
    let renderer = GpuDepthRenderer::new(&ctx);
    let pending = renderer
        .render(&ctx, &positions, 0.5 * S, &cam, 256, 256)
        .unwrap();
    let mut polls = 0;
    let image = loop {
        polls += 1;
        if let Some(img) = pending.try_take(&ctx).unwrap() {
            break img;
        }
        assert!(polls < 100_000, "the read-back never landed");
        std::thread::sleep(std::time::Duration::from_millis(1));
    };
    assert!(image.covered() > 256 * 256 / 2);
    // Bad sizes are errors, not panics.
    assert!(
        renderer
            .render(&ctx, &positions, 0.5 * S, &cam, 0, 256)
            .is_err()
    );
    assert!(
        renderer
            .render(&ctx, &positions, f32::NAN, &cam, 256, 256)
            .is_err()
    );
}
