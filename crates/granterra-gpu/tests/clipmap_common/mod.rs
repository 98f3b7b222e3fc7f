//! Shared helpers of the GPU tests: a known terrain and the image snapshot comparison.

#![allow(dead_code)]

use std::path::{Path, PathBuf};

use granterra_core::heightfield::Heightfield;

/// A known, smooth terrain of `side x side` samples at 1 m (hills, a ridge and ripples from a
/// seed), independent of the terrain generators so snapshots only change with the renderer.
pub fn known_terrain(side: usize, seed: u64) -> Heightfield {
    let mut s = seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) | 1;
    let mut next = || {
        s ^= s << 13;
        s ^= s >> 7;
        s ^= s << 17;
        (s >> 11) as f64 / (1u64 << 53) as f64
    };
    let phases: Vec<f64> = (0..6).map(|_| next() * std::f64::consts::TAU).collect();
    let mut data = Vec::with_capacity(side * side);
    for z in 0..side {
        for x in 0..side {
            let (xf, zf) = (x as f64, z as f64);
            let hills = 14.0 * (xf * 0.021 + phases[0]).sin() * (zf * 0.017 + phases[1]).cos();
            let ridge = 9.0 * (1.0 - ((xf + 2.0 * zf) * 0.013 + phases[2]).sin().abs());
            let dunes = 2.5 * ((xf * 0.8 - zf * 0.6) * 0.11 + phases[3]).sin();
            let bumps = 1.2 * (xf * 0.31 + phases[4]).sin() * (zf * 0.27 + phases[5]).sin();
            data.push((18.0 + hills + ridge + dunes + bumps) as f32);
        }
    }
    Heightfield::from_vec(side, side, 1.0, data).unwrap()
}

fn reference_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("tests")
        .join("reference")
}

fn luminance(p: &image::Rgba<u8>) -> f64 {
    0.2126 * p[0] as f64 + 0.7152 * p[1] as f64 + 0.0722 * p[2] as f64
}

/// Compares `actual` with `tests/reference/<name>.png` by luminance: the mean absolute
/// difference must stay below `max_mean` (0..255) and at most `max_outliers` (fraction) of
/// the pixels may differ by more than 32. On failure writes `<name>-actual.png` and
/// `<name>-difference.png` next to the reference. `GRANTERRA_BLESS=1` (re)writes the reference.
pub fn assert_matches_reference(
    name: &str,
    actual: &image::RgbaImage,
    max_mean: f64,
    max_outliers: f64,
) {
    let dir = reference_dir();
    std::fs::create_dir_all(&dir).unwrap();
    let reference_path = dir.join(format!("{name}.png"));
    if std::env::var("GRANTERRA_BLESS").is_ok_and(|v| v == "1") {
        actual.save(&reference_path).unwrap();
        eprintln!("blessed {}", reference_path.display());
        return;
    }
    let actual_path = dir.join(format!("{name}-actual.png"));
    let diff_path = dir.join(format!("{name}-difference.png"));
    let reference = match image::open(&reference_path) {
        Ok(img) => img.to_rgba8(),
        Err(e) => {
            actual.save(&actual_path).unwrap();
            panic!(
                "no reference {} ({e}); wrote {}; bless with GRANTERRA_BLESS=1",
                reference_path.display(),
                actual_path.display()
            );
        }
    };
    if reference.dimensions() != actual.dimensions() {
        actual.save(&actual_path).unwrap();
        panic!(
            "{name}: size {:?} differs from the reference {:?}",
            actual.dimensions(),
            reference.dimensions()
        );
    }
    let mut diff = image::RgbaImage::new(actual.width(), actual.height());
    let mut sum = 0.0;
    let mut outliers = 0usize;
    for (x, y, a) in actual.enumerate_pixels() {
        let r = reference.get_pixel(x, y);
        let d = (luminance(a) - luminance(r)).abs();
        sum += d;
        if d > 32.0 {
            outliers += 1;
        }
        let v = (d * 4.0).min(255.0) as u8;
        diff.put_pixel(x, y, image::Rgba([v, (luminance(r) * 0.25) as u8, 0, 255]));
    }
    let pixels = (actual.width() * actual.height()) as f64;
    let mean = sum / pixels;
    let outlier_share = outliers as f64 / pixels;
    if mean > max_mean || outlier_share > max_outliers {
        actual.save(&actual_path).unwrap();
        diff.save(&diff_path).unwrap();
        panic!(
            "{name}: mean luminance difference {mean:.3} (max {max_mean}), {:.3}% pixels off by > 32 (max {:.3}%); wrote {} and {}",
            outlier_share * 100.0,
            max_outliers * 100.0,
            actual_path.display(),
            diff_path.display()
        );
    }
    let _ = std::fs::remove_file(&actual_path);
    let _ = std::fs::remove_file(&diff_path);
}
