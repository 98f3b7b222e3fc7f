//! Sampling in world coordinates: bilinear heights, gradients and normals.
//!
//! World `(wx, wz)` maps to grid coordinates `gx = (wx - origin[0]) / cell_size`,
//! `gz = (wz - origin[1]) / cell_size`; points outside the grid are clamped onto its edge, so
//! the terrain continues flat-extended beyond its last row and column.

use super::{Heightfield, HeightfieldError, Rect};

impl Heightfield {
    /// Continuous grid coordinates of a world point, clamped to `[0, width - 1] x [0, depth - 1]`.
    #[inline]
    pub fn world_to_grid(&self, wx: f32, wz: f32) -> [f64; 2] {
        to_grid(
            self.origin,
            self.cell_size,
            [self.width, self.depth],
            wx,
            wz,
        )
    }

    /// World (x, z) of sample `(x, z)`, metres.
    #[inline]
    pub fn sample_to_world(&self, x: usize, z: usize) -> [f32; 2] {
        to_world(self.origin, self.cell_size, x, z)
    }

    /// Bilinear height at grid coordinates (already clamped to the grid).
    #[inline]
    fn bilinear_grid(&self, gx: f64, gz: f64) -> f64 {
        bilinear(
            &self.data,
            self.full_rect(),
            [self.width, self.depth],
            gx,
            gz,
        )
    }

    /// The samples of `rect` with this grid's placement: a [`HeightWindow`] samples them
    /// bit-identically to the whole grid. Refuses a rectangle outside the grid or smaller
    /// than 2 x 2 samples.
    pub fn window(&self, rect: Rect) -> Result<HeightWindow, HeightfieldError> {
        if rect.w < 2 || rect.h < 2 {
            return Err(HeightfieldError::InvalidSize {
                width: rect.w,
                depth: rect.h,
                reason: "a window needs at least 2 x 2 samples",
            });
        }
        Ok(HeightWindow {
            data: self.read_region(rect)?,
            rect,
            grid: [self.width, self.depth],
            cell_size: self.cell_size,
            origin: self.origin,
        })
    }

    /// The window over the samples that bilinear heights at world points within
    /// `[min_xz, max_xz]` read (one sample more on each side, clamped to the grid): what the
    /// splice of a patch whose depth image spans that box needs of a large terrain.
    pub fn window_over(
        &self,
        min_xz: [f32; 2],
        max_xz: [f32; 2],
    ) -> Result<HeightWindow, HeightfieldError> {
        self.window(box_samples(
            self.origin,
            self.cell_size,
            [self.width, self.depth],
            min_xz,
            max_xz,
        ))
    }

    /// Height at world `(wx, wz)` by bilinear interpolation of the four surrounding samples,
    /// clamped at the edges of the grid (a NaN coordinate reads as the grid's first sample).
    pub fn sample_bilinear(&self, wx: f32, wz: f32) -> f32 {
        let [gx, gz] = self.world_to_grid(wx, wz);
        self.bilinear_grid(gx, gz) as f32
    }

    /// Slope `[dh/dx, dh/dz]` (metres per metre) at world `(wx, wz)`.
    ///
    /// Central differences of the bilinear surface one cell either side; where that step would
    /// leave the grid it is shortened to the edge (one-sided at the edge itself). Exact on
    /// planes; on general terrain it is the smoothed slope the renderer lights with.
    pub fn gradient_at(&self, wx: f32, wz: f32) -> [f32; 2] {
        let [gx, gz] = self.world_to_grid(wx, wz);
        let xmax = (self.width - 1) as f64;
        let zmax = (self.depth - 1) as f64;
        let (xa, xb) = ((gx - 1.0).max(0.0), (gx + 1.0).min(xmax));
        let (za, zb) = ((gz - 1.0).max(0.0), (gz + 1.0).min(zmax));
        let c = f64::from(self.cell_size);
        let dx = (self.bilinear_grid(xb, gz) - self.bilinear_grid(xa, gz)) / ((xb - xa) * c);
        let dz = (self.bilinear_grid(gx, zb) - self.bilinear_grid(gx, za)) / ((zb - za) * c);
        [dx as f32, dz as f32]
    }

    /// Unit surface normal (y up) at world `(wx, wz)`: `normalize(-dh/dx, 1, -dh/dz)` from
    /// [`Heightfield::gradient_at`].
    pub fn normal_at(&self, wx: f32, wz: f32) -> glam::Vec3 {
        let [dx, dz] = self.gradient_at(wx, wz);
        glam::Vec3::new(-dx, 1.0, -dz).normalize()
    }
}

/// The samples bilinear heights at world points within `[min_xz, max_xz]` read, one more on
/// each side, clamped to a `grid` placed at `origin` with `cell` spacing.
fn box_samples(
    origin: [f32; 2],
    cell: f32,
    [width, depth]: [usize; 2],
    min_xz: [f32; 2],
    max_xz: [f32; 2],
) -> Rect {
    let grid = [width, depth];
    let [ax, az] = to_grid(origin, cell, grid, min_xz[0], min_xz[1]);
    let [bx, bz] = to_grid(origin, cell, grid, max_xz[0], max_xz[1]);
    let lo = |g: f64| (g.floor() as usize).saturating_sub(1);
    let hi = |g: f64, n: usize| ((g.floor() as usize) + 2).min(n - 1);
    let (x0, z0) = (lo(ax), lo(az));
    let (x1, z1) = (hi(bx, width), hi(bz, depth));
    Rect {
        x0,
        z0,
        w: x1 + 1 - x0,
        h: z1 + 1 - z0,
    }
}

/// Bilinear height at grid coordinates `(gx, gz)` (clamped to a `grid` of samples) from the
/// samples of a window of that grid: `rect` in the grid's indices, stored row by row. The
/// same operations for the whole grid and for any window holding the four samples, so the
/// same bits; a cell outside the window is pinned to its nearest one.
#[inline]
fn bilinear(data: &[f32], rect: Rect, [width, depth]: [usize; 2], gx: f64, gz: f64) -> f64 {
    // Cell index: the last cell is used for points on the far edge.
    let ix = (gx.floor() as usize).min(width - 2);
    let iz = (gz.floor() as usize).min(depth - 2);
    let ix = ix.clamp(rect.x0, rect.x1() - 2);
    let iz = iz.clamp(rect.z0, rect.z1() - 2);
    let fx = gx - ix as f64;
    let fz = gz - iz as f64;
    let stride = rect.w;
    let i = (iz - rect.z0) * stride + (ix - rect.x0);
    let h00 = f64::from(data[i]);
    let h10 = f64::from(data[i + 1]);
    let h01 = f64::from(data[i + stride]);
    let h11 = f64::from(data[i + stride + 1]);
    let a = h00 + (h10 - h00) * fx;
    let b = h01 + (h11 - h01) * fx;
    a + (b - a) * fz
}

/// A window of a heightfield's samples that keeps the whole grid's placement: world
/// coordinates, sample indices and bilinear heights are the whole grid's, bit for bit, as
/// long as the samples read lie inside it ([`Heightfield::window`], [`Heightfield::window_over`]).
/// What a worker thread holds of a large terrain to splice a patch into it.
#[derive(Debug, Clone, PartialEq)]
pub struct HeightWindow {
    data: Vec<f32>,
    rect: Rect,
    grid: [usize; 2],
    cell_size: f32,
    origin: [f32; 2],
}

impl HeightWindow {
    /// The samples it holds, in the whole grid's indices.
    pub fn rect(&self) -> Rect {
        self.rect
    }

    /// Sample spacing, metres.
    pub fn cell_size(&self) -> f32 {
        self.cell_size
    }

    /// Whether it holds `rect` and every sample bilinear heights within `[min_xz, max_xz]`
    /// read ([`Heightfield::window_over`]'s samples).
    pub fn holds(&self, rect: Rect, min_xz: [f32; 2], max_xz: [f32; 2]) -> bool {
        let w = self.rect;
        let b = box_samples(self.origin, self.cell_size, self.grid, min_xz, max_xz);
        [rect, b]
            .iter()
            .all(|r| r.x0 >= w.x0 && r.z0 >= w.z0 && r.x1() <= w.x1() && r.z1() <= w.z1())
    }

    /// World (x, z) of sample `(x, z)` of the whole grid, as [`Heightfield::sample_to_world`].
    #[inline]
    pub fn sample_to_world(&self, x: usize, z: usize) -> [f32; 2] {
        to_world(self.origin, self.cell_size, x, z)
    }

    /// Height at world `(wx, wz)` as [`Heightfield::sample_bilinear`] gives it, where the
    /// four samples around the point lie in the window (elsewhere the window's nearest cell
    /// is extended: a caller's error, checked in debug builds).
    pub fn sample_bilinear(&self, wx: f32, wz: f32) -> f32 {
        let [w, d] = self.grid;
        let [gx, gz] = to_grid(self.origin, self.cell_size, self.grid, wx, wz);
        debug_assert!(
            {
                let (ix, iz) = (
                    (gx.floor() as usize).min(w - 2),
                    (gz.floor() as usize).min(d - 2),
                );
                let r = self.rect;
                ix >= r.x0 && ix + 2 <= r.x1() && iz >= r.z0 && iz + 2 <= r.z1()
            },
            "({wx}, {wz}) reads samples outside the window {:?}",
            self.rect
        );
        bilinear(&self.data, self.rect, self.grid, gx, gz) as f32
    }
}

/// Continuous grid coordinates of world `(wx, wz)` on a `grid` of samples placed at
/// `origin` with `cell` spacing, clamped to it: what the heightfield and its windows share.
#[inline]
fn to_grid(origin: [f32; 2], cell: f32, [width, depth]: [usize; 2], wx: f32, wz: f32) -> [f64; 2] {
    let gx = (f64::from(wx) - f64::from(origin[0])) / f64::from(cell);
    let gz = (f64::from(wz) - f64::from(origin[1])) / f64::from(cell);
    [
        clamp_nan(gx, (width - 1) as f64),
        clamp_nan(gz, (depth - 1) as f64),
    ]
}

/// World (x, z) of sample `(x, z)` of a grid placed at `origin` with `cell` spacing, metres.
#[inline]
fn to_world(origin: [f32; 2], cell: f32, x: usize, z: usize) -> [f32; 2] {
    [origin[0] + x as f32 * cell, origin[1] + z as f32 * cell]
}

/// Clamps to `[0, max]`, mapping NaN to 0.
#[inline]
fn clamp_nan(v: f64, max: f64) -> f64 {
    if v.is_nan() { 0.0 } else { v.clamp(0.0, max) }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_window_samples_the_bits_of_the_whole_grid_and_knows_what_it_holds() {
        let data: Vec<f32> = (0..40 * 30)
            .map(|k| ((k * 7919) % 101) as f32 * 0.013)
            .collect();
        let mut hf = Heightfield::from_vec(40, 30, 0.126, data).unwrap();
        hf.set_origin([3.7, -1.3]);
        let (lo, hi) = (
            [3.7 + 11.3 * 0.126, -1.3 + 6.2 * 0.126],
            [3.7 + 19.9 * 0.126, -1.3 + 13.5 * 0.126],
        );
        let win = hf.window_over(lo, hi).unwrap();
        assert_eq!(
            win.rect(),
            Rect {
                x0: 10,
                z0: 5,
                w: 12,
                h: 11
            }
        );
        for k in 0..500 {
            let (a, b) = ((k * 37 % 101) as f32 / 100.0, (k * 53 % 97) as f32 / 96.0);
            let (x, z) = (lo[0] + a * (hi[0] - lo[0]), lo[1] + b * (hi[1] - lo[1]));
            assert_eq!(
                win.sample_bilinear(x, z).to_bits(),
                hf.sample_bilinear(x, z).to_bits()
            );
        }
        assert_eq!(win.sample_to_world(17, 9), hf.sample_to_world(17, 9));
        let r = |x0, z0, w, h| Rect { x0, z0, w, h };
        assert!(win.holds(r(12, 6, 6, 6), lo, hi));
        assert!(!win.holds(r(12, 6, 12, 6), lo, hi));
        assert!(!win.holds(r(12, 6, 2, 2), [lo[0] - 1.0, lo[1]], hi));
        // At the grid's corner the window is clamped to it.
        let corner = hf.window_over([3.0, -2.0], [3.9, -1.0]).unwrap();
        assert_eq!((corner.rect().x0, corner.rect().z0), (0, 0));
        assert_eq!(
            corner.sample_bilinear(3.0, -2.0),
            hf.sample_bilinear(3.0, -2.0)
        );
        assert!(hf.window(r(0, 0, 1, 5)).is_err());
        assert!(hf.window(r(39, 0, 2, 5)).is_err());
    }

    #[test]
    fn corners_and_clamping() {
        let hf = Heightfield::from_vec(2, 2, 2.0, vec![0.0, 1.0, 2.0, 3.0]).unwrap();
        assert_eq!(hf.sample_bilinear(0.0, 0.0), 0.0);
        assert_eq!(hf.sample_bilinear(2.0, 0.0), 1.0);
        assert_eq!(hf.sample_bilinear(0.0, 2.0), 2.0);
        assert_eq!(hf.sample_bilinear(2.0, 2.0), 3.0);
        assert_eq!(hf.sample_bilinear(1.0, 1.0), 1.5);
        assert_eq!(hf.sample_bilinear(-5.0, -5.0), 0.0);
        assert_eq!(hf.sample_bilinear(50.0, 50.0), 3.0);
        assert_eq!(hf.sample_bilinear(f32::NAN, f32::NAN), 0.0);
        let n = hf.normal_at(1.0, 1.0);
        assert!((n.length() - 1.0).abs() < 1e-6);
        assert!(n.y > 0.0 && n.x < 0.0 && n.z < 0.0);
    }
}
