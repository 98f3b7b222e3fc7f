//! `depth_render`: the CPU reference of the GPU depth pass, a top-down orthographic depth
//! render of particles drawn as sphere impostors that write true sphere depth.
//!
//! The camera looks straight down (-y) from `y_camera`; its near and far planes lie `near` and
//! `far` metres below it. A pixel's normalised depth `z` in `[0, 1]` is that of the highest
//! sphere surface point above the pixel centre, so the paper's formula
//! `height = y_camera - n - z (f - n)` ([`height_from_depth`]) gives the height of the
//! particle surface. The image is cleared to the far plane (depth one); a pixel no sphere
//! covers keeps it. Pixel `(i, j)` has its centre at `x = min_x + (i + 1/2) dx`,
//! `z = min_z + (j + 1/2) dz` and is stored at `depth[j * width + i]` (rows along z, like the
//! heightfield). A sphere covers the pixels whose centres lie within its radius
//! (`d^2 <= r^2`), as the GPU's fragment discard does.

use glam::Vec3;
use rayon::prelude::*;

use super::{ConvertError, finite, positive};

/// Largest image side accepted, pixels.
pub const MAX_DEPTH_SIDE: u32 = 16_384;

/// A top-down orthographic camera over a box of the world (metres).
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct OrthoCamera {
    /// Lower (x, z) of the image, metres.
    pub min_xz: [f32; 2],
    /// Upper (x, z) of the image, metres.
    pub max_xz: [f32; 2],
    /// Height of the camera, metres.
    pub y_camera: f32,
    /// Distance from the camera down to the near plane (depth 0), metres.
    pub near: f32,
    /// Distance from the camera down to the far plane (depth 1), metres.
    pub far: f32,
}

impl OrthoCamera {
    /// Refuses non-finite numbers, an empty box and `far <= near`.
    pub fn validate(&self) -> Result<(), ConvertError> {
        finite("camera.min_xz[0]", self.min_xz[0])?;
        finite("camera.min_xz[1]", self.min_xz[1])?;
        finite("camera.y_camera", self.y_camera)?;
        finite("camera.near", self.near)?;
        positive(
            "camera.max_xz[0] - min_xz[0]",
            self.max_xz[0] - self.min_xz[0],
        )?;
        positive(
            "camera.max_xz[1] - min_xz[1]",
            self.max_xz[1] - self.min_xz[1],
        )?;
        positive("camera.far - near", self.far - self.near)?;
        Ok(())
    }
    /// Normalised depth of a surface point at world height `height`.
    #[inline]
    pub fn depth_of(&self, height: f32) -> f32 {
        (self.y_camera - self.near - height) / (self.far - self.near)
    }
    /// Pixel size (x, z), metres, of a `width` x `height` image.
    pub fn pixel_size(&self, width: u32, height: u32) -> [f32; 2] {
        [
            (self.max_xz[0] - self.min_xz[0]) / width as f32,
            (self.max_xz[1] - self.min_xz[1]) / height as f32,
        ]
    }
}

/// The paper's depth-to-height formula: `height = y_camera - n - z (f - n)`.
#[inline]
pub fn height_from_depth(camera: &OrthoCamera, z: f32) -> f32 {
    camera.y_camera - camera.near - z * (camera.far - camera.near)
}

/// A depth image of a top-down orthographic render.
#[derive(Debug, Clone, PartialEq)]
pub struct DepthImage {
    /// Pixels along x.
    pub width: u32,
    /// Pixels along z.
    pub height: u32,
    /// The camera it was rendered with.
    pub camera: OrthoCamera,
    /// Normalised depths, `depth[j * width + i]`; 1 where no particle was drawn.
    pub depth: Vec<f32>,
}

impl DepthImage {
    /// Refuses a buffer that does not match the stated size or a bad camera.
    pub fn validate(&self) -> Result<(), ConvertError> {
        self.camera.validate()?;
        check_size(self.width, self.height)?;
        if self.depth.len() != self.width as usize * self.height as usize {
            return Err(ConvertError::DepthImageSize {
                width: self.width,
                height: self.height,
                got: self.depth.len(),
            });
        }
        Ok(())
    }
    /// World height of pixel `(i, j)`, or `None` where no particle was drawn.
    #[inline]
    pub fn height_at(&self, i: u32, j: u32) -> Option<f32> {
        let z = self.depth[j as usize * self.width as usize + i as usize];
        (z < 1.0).then(|| height_from_depth(&self.camera, z))
    }
    /// Pixels a particle covers.
    pub fn covered(&self) -> usize {
        self.depth.iter().filter(|&&z| z < 1.0).count()
    }
}

pub(crate) fn check_size(width: u32, height: u32) -> Result<(), ConvertError> {
    for (field, v) in [("resolution[0]", width), ("resolution[1]", height)] {
        if v == 0 || v > MAX_DEPTH_SIDE {
            return Err(ConvertError::InvalidParameter {
                field,
                value: f64::from(v),
                reason: "must be 1 to 16384 pixels",
            });
        }
    }
    Ok(())
}

/// Rows of the image one parallel task draws.
const BAND_ROWS: usize = 8;

/// The particle indices sorted by z and their z in that order, so that a band of rows finds
/// its particles by binary search ([`rasterise_rows`]).
pub(crate) fn sorted_by_z(positions: &[Vec3]) -> (Vec<u32>, Vec<f32>) {
    let mut order: Vec<u32> = (0..positions.len() as u32).collect();
    order.sort_by(|&a, &b| positions[a as usize].z.total_cmp(&positions[b as usize].z));
    let zs = order.iter().map(|&i| positions[i as usize].z).collect();
    (order, zs)
}

/// Draws the spheres (radius `r`) that reach rows `j0..` of a `w`-wide depth image into
/// `rows` (those rows, row-major, depth 1 where nothing was drawn yet): each pixel keeps the
/// highest sphere surface point above its centre. `order`/`zs` from [`sorted_by_z`]. Shared by
/// [`depth_render`] and the manager's sliced render, which are bit-identical through it.
#[allow(clippy::too_many_arguments)]
pub(crate) fn rasterise_rows(
    camera: &OrthoCamera,
    [dx, dz]: [f32; 2],
    r: f32,
    positions: &[Vec3],
    order: &[u32],
    zs: &[f32],
    w: usize,
    j0: usize,
    rows: &mut [f32],
) {
    let r2 = r * r;
    let inv_range = 1.0 / (camera.far - camera.near);
    let j1 = j0 + rows.len() / w;
    let z_lo = camera.min_xz[1] + j0 as f32 * dz - r;
    let z_hi = camera.min_xz[1] + j1 as f32 * dz + r;
    let start = zs.partition_point(|&z| z < z_lo);
    let end = zs.partition_point(|&z| z <= z_hi);
    for &pi in &order[start..end] {
        let p = positions[pi as usize];
        // Pixels whose centres may lie within r: centre i at min_x + (i + 1/2) dx.
        let i_lo = ((p.x - r - camera.min_xz[0]) / dx - 0.5).ceil().max(0.0) as usize;
        let i_hi = ((p.x + r - camera.min_xz[0]) / dx - 0.5).floor();
        if i_hi < 0.0 {
            continue;
        }
        let i_hi = (i_hi as usize).min(w - 1);
        let jj_lo = ((p.z - r - camera.min_xz[1]) / dz - 0.5)
            .ceil()
            .max(j0 as f32) as usize;
        let jj_hi = ((p.z + r - camera.min_xz[1]) / dz - 0.5).floor();
        if jj_hi < j0 as f32 {
            continue;
        }
        let jj_hi = (jj_hi as usize).min(j1 - 1);
        for j in jj_lo..=jj_hi {
            let cz = camera.min_xz[1] + (j as f32 + 0.5) * dz - p.z;
            let row = &mut rows[(j - j0) * w..(j - j0 + 1) * w];
            for (i, px) in row.iter_mut().enumerate().take(i_hi + 1).skip(i_lo) {
                let cx = camera.min_xz[0] + (i as f32 + 0.5) * dx - p.x;
                let d2 = cx * cx + cz * cz;
                if d2 > r2 {
                    continue;
                }
                let top = p.y + (r2 - d2).sqrt();
                let z = ((camera.y_camera - camera.near - top) * inv_range).max(0.0);
                if z < *px {
                    *px = z;
                }
            }
        }
    }
}

/// Renders particles (world positions, metres, all of radius `radius_m`) into a `width` x
/// `height` depth image seen by `camera`: for each pixel the highest sphere surface point above
/// its centre. Errors: a bad camera or size, a non-positive radius, a non-finite position.
pub fn depth_render(
    positions: &[Vec3],
    radius_m: f32,
    camera: &OrthoCamera,
    width: u32,
    height: u32,
) -> Result<DepthImage, ConvertError> {
    camera.validate()?;
    check_size(width, height)?;
    positive("radius_m", radius_m)?;
    if let Some(index) = positions.iter().position(|p| !p.is_finite()) {
        return Err(ConvertError::NonFiniteParticle { index });
    }
    let (w, h) = (width as usize, height as usize);
    let [dx, dz] = camera.pixel_size(width, height);
    let r = radius_m;
    let (order, zs) = sorted_by_z(positions);
    let mut depth = vec![1.0f32; w * h];
    depth
        .par_chunks_mut(w * BAND_ROWS)
        .enumerate()
        .for_each(|(band, rows)| {
            rasterise_rows(
                camera,
                [dx, dz],
                r,
                positions,
                &order,
                &zs,
                w,
                band * BAND_ROWS,
                rows,
            );
        });
    Ok(DepthImage {
        width,
        height,
        camera: *camera,
        depth,
    })
}
