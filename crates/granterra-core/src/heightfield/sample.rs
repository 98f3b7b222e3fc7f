//! Sampling in world coordinates: bilinear heights, gradients and normals.
//!
//! World `(wx, wz)` maps to grid coordinates `gx = (wx - origin[0]) / cell_size`,
//! `gz = (wz - origin[1]) / cell_size`; points outside the grid are clamped onto its edge, so
//! the terrain continues flat-extended beyond its last row and column.

use super::Heightfield;

impl Heightfield {
    /// Continuous grid coordinates of a world point, clamped to `[0, width - 1] x [0, depth - 1]`.
    #[inline]
    pub fn world_to_grid(&self, wx: f32, wz: f32) -> [f64; 2] {
        let gx = (f64::from(wx) - f64::from(self.origin[0])) / f64::from(self.cell_size);
        let gz = (f64::from(wz) - f64::from(self.origin[1])) / f64::from(self.cell_size);
        [
            clamp_nan(gx, (self.width - 1) as f64),
            clamp_nan(gz, (self.depth - 1) as f64),
        ]
    }

    /// World (x, z) of sample `(x, z)`, metres.
    #[inline]
    pub fn sample_to_world(&self, x: usize, z: usize) -> [f32; 2] {
        [
            self.origin[0] + x as f32 * self.cell_size,
            self.origin[1] + z as f32 * self.cell_size,
        ]
    }

    /// Bilinear height at grid coordinates (already clamped to the grid).
    #[inline]
    fn bilinear_grid(&self, gx: f64, gz: f64) -> f64 {
        // Cell index: the last cell is used for points on the far edge.
        let ix = (gx.floor() as usize).min(self.width - 2);
        let iz = (gz.floor() as usize).min(self.depth - 2);
        let fx = gx - ix as f64;
        let fz = gz - iz as f64;
        let i = iz * self.width + ix;
        let h00 = f64::from(self.data[i]);
        let h10 = f64::from(self.data[i + 1]);
        let h01 = f64::from(self.data[i + self.width]);
        let h11 = f64::from(self.data[i + self.width + 1]);
        let a = h00 + (h10 - h00) * fx;
        let b = h01 + (h11 - h01) * fx;
        a + (b - a) * fz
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

/// Clamps to `[0, max]`, mapping NaN to 0.
#[inline]
fn clamp_nan(v: f64, max: f64) -> f64 {
    if v.is_nan() { 0.0 } else { v.clamp(0.0, max) }
}

#[cfg(test)]
mod tests {
    use super::*;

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
