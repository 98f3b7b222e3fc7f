//! What the splice's 3x3 Gaussians smooth: the change the granules made (the default) or the
//! spliced heights (the paper's). A revert of an untouched patch keeps the terrain's own
//! relief under it with the first, and rounds it off with the second; both filter a change
//! the same way.

mod convert_support;

use convert_support::*;
use granterra_core::convert::{
    DepthImage, Smoothing, ToHeightfieldOptions, camera_for_patch, splice_depth,
};
use granterra_core::heightfield::{Heightfield, Rect};

/// A depth image of the patch whose pixels show `surface(x, z)` at the nearest heightfield
/// sample: every sample's footprint then averages to exactly that sample's height.
fn image_of(hf: &Heightfield, surface: impl Fn(usize, usize) -> f32) -> DepthImage {
    let spec = test_spec();
    let cam = camera_for_patch(hf, &spec, &[], 0.5 * S).unwrap();
    let (w, h) = (256u32, 256u32);
    let [dx, dz] = cam.pixel_size(w, h);
    let c = hf.cell_size();
    let mut depth = Vec::with_capacity((w * h) as usize);
    for j in 0..h {
        let z = cam.min_xz[1] + (j as f32 + 0.5) * dz;
        for i in 0..w {
            let x = cam.min_xz[0] + (i as f32 + 0.5) * dx;
            let [o0, o1] = hf.origin();
            let sx = (((x - o0) / c).round().max(0.0) as usize).min(hf.width() - 1);
            let sz = (((z - o1) / c).round().max(0.0) as usize).min(hf.depth() - 1);
            let y = surface(sx, sz);
            depth.push((cam.y_camera - cam.near - y) / (cam.far - cam.near));
        }
    }
    DepthImage {
        width: w,
        height: h,
        camera: cam,
        depth,
    }
}

fn splice(hf0: &Heightfield, image: &DepthImage, smoothing: Smoothing) -> Heightfield {
    let mut hf = hf0.clone();
    let opts = ToHeightfieldOptions {
        smoothing,
        ..Default::default()
    };
    splice_depth(&mut hf, &test_spec(), image, &opts).unwrap();
    hf
}

fn max_abs_diff(a: &Heightfield, b: &Heightfield, r: Rect) -> f32 {
    let mut m = 0.0f32;
    for z in r.z0..r.z1() {
        for x in r.x0..r.x1() {
            m = m.max((a.get(x, z) - b.get(x, z)).abs());
        }
    }
    m
}

#[test]
fn an_untouched_revert_keeps_the_relief_only_when_the_change_is_smoothed() {
    let hf0 = rough_terrain();
    let rect = test_spec().rect(&hf0).unwrap();
    let blended = rect.grown_within(2, hf0.width(), hf0.depth());
    let image = image_of(&hf0, |x, z| hf0.get(x, z));
    let kept = splice(&hf0, &image, Smoothing::Change);
    let rounded = splice(&hf0, &image, Smoothing::Heights);
    let kept_err = max_abs_diff(&kept, &hf0, blended);
    let rounded_err = max_abs_diff(&rounded, &hf0, blended);
    println!(
        "untouched rough patch: change smoothed {kept_err:.2e} m, heights smoothed {rounded_err:.4} m"
    );
    assert!(
        kept_err < 1e-4,
        "smoothing the change moved the terrain by {kept_err} m"
    );
    assert!(
        rounded_err > 0.01,
        "the paper's smoothing of the heights should round this relief off ({rounded_err} m)"
    );
}

#[test]
fn a_change_is_smoothed_the_same_way_by_both() {
    let hf0 = rough_terrain();
    let rect = test_spec().rect(&hf0).unwrap();
    let blended = rect.grown_within(2, hf0.width(), hf0.depth());
    // A crater 0.4 m deep in the middle, a rim around it, and the whole patch 0.1 m lower.
    let (cx, cz) = (
        (rect.x0 + rect.x1()) as f32 * 0.5,
        (rect.z0 + rect.z1()) as f32 * 0.5,
    );
    let dent = |x: usize, z: usize| {
        let r2 = (x as f32 - cx).powi(2) + (z as f32 - cz).powi(2);
        -0.1 - 0.4 * (-r2 / 4.0).exp() + 0.15 * (-(r2.sqrt() - 3.0).powi(2)).exp()
    };
    let image = image_of(&hf0, |x, z| hf0.get(x, z) + dent(x, z));
    let change = splice(&hf0, &image, Smoothing::Change);
    let heights = splice(&hf0, &image, Smoothing::Heights);
    // Linearity: G(h0 + dh) - G(h0) = G(dh), so heights - G(h0) + h0 is the smoothed change.
    let mut g0 = hf0.clone();
    g0.gaussian_3x3(rect).unwrap();
    g0.gaussian_3x3_border(blended, 4).unwrap();
    let mut worst = 0.0f32;
    for z in blended.z0..blended.z1() {
        for x in blended.x0..blended.x1() {
            let want = heights.get(x, z) - g0.get(x, z) + hf0.get(x, z);
            worst = worst.max((change.get(x, z) - want).abs());
        }
    }
    assert!(
        worst < 1e-4,
        "the smoothed change differs from G(h) - G(h0) by {worst} m"
    );
    // The crater is there, smoothed: its centre sits well below the terrain.
    let (ix, iz) = (cx.round() as usize, cz.round() as usize);
    let depth = hf0.get(ix, iz) - change.get(ix, iz);
    assert!(depth > 0.3, "crater {depth} m deep, dug 0.5 m");
    // Outside the blended band nothing moved.
    let wide = blended.grown_within(1, hf0.width(), hf0.depth());
    for z in wide.z0..wide.z1() {
        for x in wide.x0..wide.x1() {
            let inside = x >= blended.x0 && x < blended.x1() && z >= blended.z0 && z < blended.z1();
            if !inside {
                assert_eq!(change.get(x, z), hf0.get(x, z), "sample ({x}, {z}) moved");
            }
        }
    }
}
