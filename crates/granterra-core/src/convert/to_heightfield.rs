//! Granules -> heightfield: depth render, depth to height, sampling at the heightfield's
//! points, the 3x3 Gaussian, the splice and the border blend.

use glam::Vec3;
use rayon::prelude::*;

use super::depth::{DepthImage, OrthoCamera, check_size, depth_render};
use super::patch::PatchSpec;
use super::{ConvertError, positive};
use crate::heightfield::{HeightWindow, Heightfield, Rect};

/// Options of [`to_heightfield`] and [`splice_depth`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ToHeightfieldOptions {
    /// Depth image size (x, z), pixels (default 1024 x 1024, the paper's).
    pub resolution: [u32; 2],
    /// Width of the border blend, samples: after the splice the 3x3 Gaussian runs over a band
    /// of this many samples either side of the patch's edge (default 2; 0 turns it off).
    pub border_ring: usize,
    /// What the two 3x3 Gaussians smooth (default [`Smoothing::Change`]).
    pub smoothing: Smoothing,
}

/// What the 3x3 Gaussians of a splice are applied to.
///
/// Both filter the depth render's granule-scale noise out of the spliced samples and hide the
/// seam at the patch's border. They differ in what else they touch. The filters are linear, so
/// for heights `h = h0 + dh` (the terrain before the splice plus the change the simulation
/// made) the paper's `G(h)` is `G(h0) + G(dh)`: it also smooths the terrain's own relief
/// under the patch, every time a patch reverts there. `Change` writes `h0 + G(dh)`: the same
/// smoothing of what the granules changed (a crater, a rim, the settled bed's noise) and none
/// of the relief that was there before.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Smoothing {
    /// Smooth the change the simulation made: `h0 + G(h - h0)` (the default).
    #[default]
    Change,
    /// Smooth the spliced heights themselves, as the paper does: `G(h)`.
    Heights,
}

impl Default for ToHeightfieldOptions {
    fn default() -> Self {
        Self {
            resolution: [1024, 1024],
            border_ring: 2,
            smoothing: Smoothing::Change,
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
/// Steps 3 and 4 filter the heights (`Smoothing::Heights`, the paper's) or the change from the
/// heights before the splice (`Smoothing::Change`, the default; see [`Smoothing`]).
///
/// Errors: a patch outside the heightfield, a depth image of the wrong size or with a bad
/// camera; nothing is written then.
pub fn splice_depth(
    hf: &mut Heightfield,
    spec: &PatchSpec,
    image: &DepthImage,
    opts: &ToHeightfieldOptions,
) -> Result<SpliceReport, ConvertError> {
    let rect = spec.rect(hf)?;
    let sampled = sample_depth(&*hf, rect, spec, image)?;
    splice_sampled(hf, spec, &sampled, opts)
}

/// A depth image reduced to the heightfield's samples over a patch: steps 1 and 2 of
/// [`splice_depth`] ([`sample_depth_in_window`]), what [`splice_sampled`] writes.
#[derive(Debug, Clone, PartialEq)]
pub struct SampledDepth {
    /// The patch's samples, in the heightfield's indices.
    pub rect: Rect,
    /// The new height of each sample of `rect`, row by row, before any smoothing.
    pub heights: Vec<f32>,
    /// Fraction of the image's pixels a particle covered.
    pub covered_fraction: f32,
}

/// What steps 1 and 2 of a splice read of the terrain: a whole heightfield or a
/// [`HeightWindow`] of it, which give the same bits.
trait TerrainSamples: Sync {
    fn sample_bilinear(&self, wx: f32, wz: f32) -> f32;
    fn sample_to_world(&self, x: usize, z: usize) -> [f32; 2];
    fn cell_size(&self) -> f32;
}

impl TerrainSamples for Heightfield {
    fn sample_bilinear(&self, wx: f32, wz: f32) -> f32 {
        Heightfield::sample_bilinear(self, wx, wz)
    }
    fn sample_to_world(&self, x: usize, z: usize) -> [f32; 2] {
        Heightfield::sample_to_world(self, x, z)
    }
    fn cell_size(&self) -> f32 {
        Heightfield::cell_size(self)
    }
}

impl TerrainSamples for HeightWindow {
    fn sample_bilinear(&self, wx: f32, wz: f32) -> f32 {
        HeightWindow::sample_bilinear(self, wx, wz)
    }
    fn sample_to_world(&self, x: usize, z: usize) -> [f32; 2] {
        HeightWindow::sample_to_world(self, x, z)
    }
    fn cell_size(&self) -> f32 {
        HeightWindow::cell_size(self)
    }
}

/// Steps 1 and 2 of [`splice_depth`] for the patch's samples `rect` (`spec.rect` of the
/// heightfield `window` was taken from), reading the terrain from `window` alone: the
/// pixels' heights (the bedrock under empty ones) and their means at the samples, bit for
/// bit what [`splice_depth`] computes from the whole heightfield. The window must hold the
/// samples under the image's box ([`Heightfield::window_over`] of the camera's `min_xz`,
/// `max_xz`); errors: a bad image, a `rect` or a camera box outside the window.
pub fn sample_depth_in_window(
    window: &HeightWindow,
    rect: Rect,
    spec: &PatchSpec,
    image: &DepthImage,
) -> Result<SampledDepth, ConvertError> {
    let cam = &image.camera;
    if !window.holds(rect, cam.min_xz, cam.max_xz) {
        return Err(ConvertError::Mismatch(format!(
            "the terrain window {:?} does not hold the patch's samples {rect:?} and its image's box",
            window.rect()
        )));
    }
    sample_depth(window, rect, spec, image)
}

fn sample_depth<T: TerrainSamples>(
    hf: &T,
    rect: Rect,
    spec: &PatchSpec,
    image: &DepthImage,
) -> Result<SampledDepth, ConvertError> {
    image.validate()?;
    let cam = &image.camera;
    let (w, h) = (image.width as usize, image.height as usize);
    let [dx, dz] = cam.pixel_size(image.width, image.height);
    // Pixel heights, bedrock where no particle was drawn.
    let mut heights = vec![0.0f32; w * h];
    heights.par_chunks_mut(w).enumerate().for_each(|(j, row)| {
        let z = cam.min_xz[1] + (j as f32 + 0.5) * dz;
        for (i, out) in row.iter_mut().enumerate() {
            *out = match image.height_at(i as u32, j as u32) {
                Some(y) => y,
                None => {
                    let x = cam.min_xz[0] + (i as f32 + 0.5) * dx;
                    hf.sample_bilinear(x, z) - spec.depth_m
                }
            };
        }
    });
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
    Ok(SampledDepth {
        rect,
        heights: sampled,
        covered_fraction: image.covered() as f32 / (w * h) as f32,
    })
}

/// Steps 3 and 4 of [`splice_depth`]: writes a patch's sampled heights into the heightfield
/// with the smoothing and the border blend, and reports the volumes. Errors: samples of
/// another rectangle than the patch's or of the wrong length; nothing is written then.
pub fn splice_sampled(
    hf: &mut Heightfield,
    spec: &PatchSpec,
    sampled: &SampledDepth,
    opts: &ToHeightfieldOptions,
) -> Result<SpliceReport, ConvertError> {
    let rect = spec.rect(hf)?;
    if sampled.rect != rect || sampled.heights.len() != rect.w * rect.h {
        return Err(ConvertError::Mismatch(format!(
            "{} sampled heights over {:?} for the patch's samples {rect:?}",
            sampled.heights.len(),
            sampled.rect
        )));
    }
    let sampled_h = &sampled.heights;
    let k = opts.border_ring;
    let blended = rect.grown_within(k, hf.width(), hf.depth());
    let datum = hf
        .read_region(blended)?
        .iter()
        .copied()
        .fold(f32::INFINITY, f32::min)
        .min(sampled_h.iter().copied().fold(f32::INFINITY, f32::min))
        - spec.depth_m;
    let volume_before_m3 = hf.region_volume(blended, datum)?;
    match opts.smoothing {
        Smoothing::Heights => {
            hf.write_region(rect, sampled_h)?;
            hf.gaussian_3x3(rect)?;
            if k > 0 {
                hf.gaussian_3x3_border(blended, 2 * k)?;
            }
        }
        Smoothing::Change => smooth_change(hf, rect, blended, sampled_h, k)?,
    }
    let volume_after_m3 = hf.region_volume(blended, datum)?;
    Ok(SpliceReport {
        rect,
        blended,
        covered_fraction: sampled.covered_fraction,
        volume_before_m3,
        volume_after_m3,
    })
}

/// Writes `sampled` over `rect` as the terrain before it plus the change, the change filtered
/// by the same two 3x3 Gaussians [`splice_depth`] applies to heights under
/// [`Smoothing::Heights`]: over `rect`, then along the border of `blended` (`2 k` samples).
///
/// The change lives on a grid of `blended` plus a one-sample frame, so the filters see what
/// they see on the heightfield: no change outside `rect`, and at the heightfield's own edges
/// the clamped neighbour, as [`Heightfield::gaussian_3x3`] clamps.
fn smooth_change(
    hf: &mut Heightfield,
    rect: Rect,
    blended: Rect,
    sampled: &[f32],
    k: usize,
) -> Result<(), ConvertError> {
    let before = hf.read_region(blended)?;
    let (fw, fh) = (blended.w + 2, blended.h + 2);
    let change_at = |x: usize, z: usize| -> f32 {
        if x >= rect.x0 && x < rect.x1() && z >= rect.z0 && z < rect.z1() {
            let i = (z - rect.z0) * rect.w + (x - rect.x0);
            sampled[i] - hf.get(x, z)
        } else {
            0.0
        }
    };
    let mut frame = Vec::with_capacity(fw * fh);
    for fz in 0..fh {
        let z = (blended.z0 as i64 + fz as i64 - 1).clamp(0, hf.depth() as i64 - 1) as usize;
        for fx in 0..fw {
            let x = (blended.x0 as i64 + fx as i64 - 1).clamp(0, hf.width() as i64 - 1) as usize;
            frame.push(change_at(x, z));
        }
    }
    let mut dh = Heightfield::from_vec(fw, fh, hf.cell_size(), frame)?;
    let inner = |r: Rect| Rect {
        x0: r.x0 - blended.x0 + 1,
        z0: r.z0 - blended.z0 + 1,
        w: r.w,
        h: r.h,
    };
    dh.gaussian_3x3(inner(rect))?;
    if k > 0 {
        dh.gaussian_3x3_border(inner(blended), 2 * k)?;
    }
    let b = inner(blended);
    let mut out = Vec::with_capacity(blended.w * blended.h);
    for z in 0..blended.h {
        for x in 0..blended.w {
            out.push(before[z * blended.w + x] + dh.get(b.x0 + x, b.z0 + z));
        }
    }
    hf.write_region(blended, &out)?;
    Ok(())
}
