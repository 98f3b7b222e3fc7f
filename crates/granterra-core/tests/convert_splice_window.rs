//! A revert's splice computed from a window of the terrain (what the depth thread holds)
//! writes the same bits as the splice from the whole heightfield, on a grid whose placement
//! rounds (cell 0.126 m, origin off the integers), at a corner of the grid and inside it.

use glam::Vec3;
use granterra_core::convert::{
    PatchSpec, Smoothing, ToHeightfieldOptions, camera_for_patch, depth_render,
    sample_depth_in_window, splice_depth, splice_sampled,
};
use granterra_core::heightfield::{Heightfield, Rect};

const CELL: f32 = 0.126;

/// 120 x 100 samples of rolling relief at `CELL`, placed at (3.7, -1.3).
fn terrain() -> Heightfield {
    let (w, d) = (120, 100);
    let mut data = Vec::with_capacity(w * d);
    for z in 0..d {
        for x in 0..w {
            let (fx, fz) = (x as f32 * CELL, z as f32 * CELL);
            data.push(2.0 + 0.3 * (0.9 * fx).sin() * (1.3 * fz).cos() + 0.05 * (7.0 * fx).sin());
        }
    }
    let mut hf = Heightfield::from_vec(w, d, CELL, data).unwrap();
    hf.set_origin([3.7, -1.3]);
    hf
}

/// Particles over part of the patch only (the rest of the image shows the bedrock), a crater
/// pressed into the middle.
fn particles(hf: &Heightfield, spec: &PatchSpec) -> Vec<Vec3> {
    let r = 0.5 * spec.particle_scale_m;
    let [x0, z0] = spec.min_m();
    let mut out = Vec::new();
    let n = (spec.size_m / spec.particle_scale_m) as usize;
    for j in 0..n {
        for i in 0..(2 * n / 3) {
            let x = x0 + (i as f32 + 0.5) * spec.particle_scale_m;
            let z = z0 + (j as f32 + 0.5) * spec.particle_scale_m;
            let [cx, cz] = spec.center_m;
            let dent = 0.2 * (-((x - cx).powi(2) + (z - cz).powi(2)) / 0.3).exp();
            out.push(Vec3::new(x, hf.sample_bilinear(x, z) - r - dent, z));
        }
    }
    out
}

fn check(spec: PatchSpec, smoothing: Smoothing) {
    let hf0 = terrain();
    let pos = particles(&hf0, &spec);
    let radius = 0.5 * spec.particle_scale_m;
    let cam = camera_for_patch(&hf0, &spec, &pos, radius).unwrap();
    let image = depth_render(&pos, radius, &cam, 200, 200).unwrap();
    let opts = ToHeightfieldOptions {
        resolution: [200, 200],
        smoothing,
        ..Default::default()
    };
    let mut whole = hf0.clone();
    let a = splice_depth(&mut whole, &spec, &image, &opts).unwrap();

    let rect = spec.rect(&hf0).unwrap();
    let window = hf0.window_over(cam.min_xz, cam.max_xz).unwrap();
    let wr = window.rect();
    assert!(
        wr.w * wr.h < hf0.width() * hf0.depth() / 3,
        "the window {wr:?} is not a small part of the grid"
    );
    let sampled = sample_depth_in_window(&window, rect, &spec, &image).unwrap();
    let mut windowed = hf0.clone();
    let b = splice_sampled(&mut windowed, &spec, &sampled, &opts).unwrap();
    let changed = (0..hf0.data().len())
        .filter(|&k| hf0.data()[k] != whole.data()[k])
        .count();
    println!(
        "{spec:?} {smoothing:?}: window {wr:?}, {changed} samples changed, volume {:.4} -> {:.4} m3",
        a.volume_before_m3, a.volume_after_m3
    );
    assert!(
        changed > rect.w * rect.h / 2,
        "the splice changed only {changed} samples"
    );
    assert_eq!(a, b, "the reports differ");
    assert!(
        whole.data() == windowed.data(),
        "the windowed splice differs from the whole one"
    );

    // A window that misses the image's box is refused, and nothing is computed from it.
    let small = hf0
        .window(Rect {
            x0: rect.x0 + 1,
            z0: rect.z0 + 1,
            w: rect.w - 2,
            h: rect.h - 2,
        })
        .unwrap();
    let err = sample_depth_in_window(&small, rect, &spec, &image).unwrap_err();
    assert!(err.to_string().contains("does not hold"), "{err}");
    // Samples of another rectangle are refused and nothing is written.
    let mut other = sampled.clone();
    other.rect.x0 += 1;
    let mut untouched = hf0.clone();
    assert!(splice_sampled(&mut untouched, &spec, &other, &opts).is_err());
    assert!(untouched.data() == hf0.data());
}

#[test]
fn the_windowed_splice_writes_the_same_bits_inside_the_grid() {
    let spec = PatchSpec {
        center_m: [3.7 + 60.3 * CELL, -1.3 + 47.6 * CELL],
        size_m: 3.0,
        particle_scale_m: 0.1,
        depth_m: 0.4,
    };
    check(spec, Smoothing::Change);
    check(spec, Smoothing::Heights);
}

#[test]
fn the_windowed_splice_writes_the_same_bits_at_a_corner_of_the_grid() {
    // The patch's square reaches the grid's first samples: the window is clamped there and
    // the border blend meets the grid's edge.
    let spec = PatchSpec {
        center_m: [3.7 + 1.52, -1.3 + 1.52],
        size_m: 3.0,
        particle_scale_m: 0.1,
        depth_m: 0.4,
    };
    check(spec, Smoothing::Change);
}
