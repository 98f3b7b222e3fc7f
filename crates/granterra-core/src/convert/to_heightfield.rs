//! Granules -> heightfield: depth render, depth to height, sampling at the heightfield's
//! points, the 3x3 Gaussian, the splice and the border blend.

use glam::Vec3;
use rayon::prelude::*;

use super::depth::{DepthImage, OrthoCamera, check_size, depth_render};
use super::patch::PatchSpec;
use super::{ConvertError, positive};
use crate::heightfield::{Heightfield, Rect};

/// Options of [`to_heightfield`] and [`splice_depth`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ToHeightfieldOptions {
    /// Depth image size (x, z), pixels (default 1024 x 1024, the paper's).
    pub resolution: [u32; 2],
    /// Width of the border blend, samples: after the splice the 3x3 Gaussian runs over a band
    /// of this many samples either side of the patch's edge (default 2; 0 turns it off).
    pub border_ring: usize,
}

impl Default for ToHeightfieldOptions {
    fn default() -> Self {
        Self {
            resolution: [1024, 1024],
            border_ring: 2,
        }
    }
}

/// What a splice changed.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SpliceReport {
    /// The heightfield samples overwritten (those inside the patch).
    pub rect: Rect,
    /// The samples touched in all, the border band included (all marked dirty).
    pub blended: Rect,
    /// Fraction of the depth image's pixels a particle covered.
    pub covered_fraction: f32,
    /// Volume over `blended` above its lowest bedrock before the splice, cubic metres.
    pub volume_before_m3: f64,
    /// The same volume after the splice, cubic metres.
    pub volume_after_m3: f64,
}

/// The camera of a patch's depth render: the patch square grown by half a heightfield cell on
/// each side (so every sample inside has its whole footprint in the image), from above the
/// highest particle down past the bedrock.
pub fn camera_for_patch(
    hf: &Heightfield,
    spec: &PatchSpec,
    positions: &[Vec3],
    radius_m: f32,
) -> Result<OrthoCamera, ConvertError> {
    let rect = spec.rect(hf)?;
    positive("radius_m", radius_m)?;
    let region = hf.read_region(rect)?;
    let (lo_h, hi_h) = region
        .iter()
        .fold((f32::INFINITY, f32::NEG_INFINITY), |(a, b), &h| {
            (a.min(h), b.max(h))
        });
    let top = positions
        .iter()
        .filter(|p| p.is_finite())
        .map(|p| p.y + radius_m)
        .fold(hi_h, f32::max);
    let bottom = positions
        .iter()
        .filter(|p| p.is_finite())
        .map(|p| p.y - radius_m)
        .fold(lo_h - spec.depth_m, f32::min);
    let half = 0.5 * hf.cell_size();
    let (lo, hi) = (spec.min_m(), spec.max_m());
    let margin = radius_m;
    let y_camera = top + margin;
    Ok(OrthoCamera {
        min_xz: [lo[0] - half, lo[1] - half],
        max_xz: [hi[0] + half, hi[1] + half],
        y_camera,
        near: 0.5 * margin,
        far: y_camera - bottom + margin,
    })
}

/// Converts particles (world positions, metres, radius `radius_m`) back into the heightfield
/// over the patch: [`camera_for_patch`], [`depth_render`] at `opts.resolution`, then
/// [`splice_depth`].
pub fn to_heightfield(
    hf: &mut Heightfield,
    spec: &PatchSpec,
    positions: &[Vec3],
    radius_m: f32,
    opts: &ToHeightfieldOptions,
) -> Result<SpliceReport, ConvertError> {
    check_size(opts.resolution[0], opts.resolution[1])?;
    let camera = camera_for_patch(hf, spec, positions, radius_m)?;
    let image = depth_render(
        positions,
        radius_m,
        &camera,
        opts.resolution[0],
        opts.resolution[1],
    )?;
    splice_depth(hf, spec, &image, opts)
}

/// Splices a depth image (from [`depth_render`] or the GPU pass) into the heightfield.
///
/// 1. Each pixel's height is `height = y_camera - n - z (f - n)`; a pixel no particle
///    covered takes the bedrock (the heightfield as it stands, minus the patch depth: the sand
///    there is gone).
/// 2. Each heightfield sample inside the patch takes the mean height of the pixels whose
///    centres lie within its cell-sized footprint (half a cell either side; the nearest pixel
///    where the image is coarser than the grid). The mean, rather than one pixel, keeps the
///    bumps between the top spheres out of the terrain.
/// 3. The samples are written with `write_region` (marking them dirty) and smoothed with the
///    paper's 3x3 Gaussian.
/// 4. The 3x3 Gaussian runs along the border, over `opts.border_ring` samples either side of
///    the patch's edge.
///
/// Errors: a patch outside the heightfield, a depth image of the wrong size or with a bad
/// camera; nothing is written then.
pub fn splice_depth(
    hf: &mut Heightfield,
    spec: &PatchSpec,
    image: &DepthImage,
    opts: &ToHeightfieldOptions,
) -> Result<SpliceReport, ConvertError> {
    image.validate()?;
    let rect = spec.rect(hf)?;
    let cam = &image.camera;
    let (w, h) = (image.width as usize, image.height as usize);
    let [dx, dz] = cam.pixel_size(image.width, image.height);
    // Pixel heights, bedrock where no particle was drawn.
    let mut heights = vec![0.0f32; w * h];
    {
        let hf_ro: &Heightfield = hf;
        heights.par_chunks_mut(w).enumerate().for_each(|(j, row)| {
            let z = cam.min_xz[1] + (j as f32 + 0.5) * dz;
            for (i, out) in row.iter_mut().enumerate() {
                *out = match image.height_at(i as u32, j as u32) {
                    Some(y) => y,
                    None => {
                        let x = cam.min_xz[0] + (i as f32 + 0.5) * dx;
                        hf_ro.sample_bilinear(x, z) - spec.depth_m
                    }
                };
            }
        });
    }
    let c = hf.cell_size();
    let pixel_range = |centre: f32, min: f32, step: f32, n: usize| -> (usize, usize) {
        let a = ((centre - 0.5 * c - min) / step - 0.5).ceil();
        let b = ((centre + 0.5 * c - min) / step - 0.5).floor();
        let a = a.clamp(0.0, (n - 1) as f32) as usize;
        let b = b.clamp(0.0, (n - 1) as f32) as usize;
        if b < a {
            // Coarser than the grid: the nearest pixel.
            let k = ((centre - min) / step - 0.5)
                .round()
                .clamp(0.0, (n - 1) as f32) as usize;
            (k, k)
        } else {
            (a, b)
        }
    };
    let mut sampled = Vec::with_capacity(rect.w * rect.h);
    for sz in rect.z0..rect.z1() {
        for sx in rect.x0..rect.x1() {
            let [wx, wz] = hf.sample_to_world(sx, sz);
            let (i0, i1) = pixel_range(wx, cam.min_xz[0], dx, w);
            let (j0, j1) = pixel_range(wz, cam.min_xz[1], dz, h);
            let mut acc = 0.0f64;
            for j in j0..=j1 {
                for &v in &heights[j * w + i0..=j * w + i1] {
                    acc += f64::from(v);
                }
            }
            sampled.push((acc / ((i1 - i0 + 1) * (j1 - j0 + 1)) as f64) as f32);
        }
    }
    let k = opts.border_ring;
    let blended = rect.grown_within(k, hf.width(), hf.depth());
    let datum = hf
        .read_region(blended)?
        .iter()
        .copied()
        .fold(f32::INFINITY, f32::min)
        .min(sampled.iter().copied().fold(f32::INFINITY, f32::min))
        - spec.depth_m;
    let volume_before_m3 = hf.region_volume(blended, datum)?;
    hf.write_region(rect, &sampled)?;
    hf.gaussian_3x3(rect)?;
    if k > 0 {
        hf.gaussian_3x3_border(blended, 2 * k)?;
    }
    let volume_after_m3 = hf.region_volume(blended, datum)?;
    Ok(SpliceReport {
        rect,
        blended,
        covered_fraction: image.covered() as f32 / (w * h) as f32,
        volume_before_m3,
        volume_after_m3,
    })
}
