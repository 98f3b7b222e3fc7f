//! Region reads and writes, the paper's 3x3 Gaussian filter and volumes.
//!
//! A region is a [`Rect`] of samples; its heights travel as a row-major `Vec<f32>` of
//! `rect.w * rect.h` values (`buf[(z - rect.z0) * rect.w + (x - rect.x0)]`), the same layout
//! as the grid itself. Every write marks the written rectangle dirty.

use super::{Heightfield, HeightfieldError, Rect};

/// The paper's 3x3 Gaussian kernel (`1 2 1 / 2 4 2 / 1 2 1`, divided by 16), row-major.
pub const GAUSSIAN_3X3: [f32; 9] = [1.0, 2.0, 1.0, 2.0, 4.0, 2.0, 1.0, 2.0, 1.0];

impl Heightfield {
    /// Refuses a rectangle that does not lie inside the grid (an empty one inside is accepted).
    pub fn check_rect(&self, rect: Rect) -> Result<(), HeightfieldError> {
        let inside = rect
            .x0
            .checked_add(rect.w)
            .is_some_and(|x1| x1 <= self.width)
            && rect
                .z0
                .checked_add(rect.h)
                .is_some_and(|z1| z1 <= self.depth);
        if inside {
            Ok(())
        } else {
            Err(HeightfieldError::RegionOutside(
                rect, self.width, self.depth,
            ))
        }
    }

    /// Copies the heights of `rect` out, row-major (`rect.w` values per row).
    pub fn read_region(&self, rect: Rect) -> Result<Vec<f32>, HeightfieldError> {
        self.check_rect(rect)?;
        let mut out = Vec::with_capacity(rect.w * rect.h);
        for z in rect.z0..rect.z1() {
            let row = z * self.width;
            out.extend_from_slice(&self.data[row + rect.x0..row + rect.x1()]);
        }
        Ok(out)
    }

    /// A heightfield of the samples of `rect` alone, placed where they lie in the world (its
    /// origin at sample `(rect.x0, rect.z0)`): what a worker converting one patch needs of a
    /// large terrain. Refuses a rectangle outside the grid or smaller than 2 x 2 samples.
    pub fn crop(&self, rect: Rect) -> Result<Heightfield, HeightfieldError> {
        let data = self.read_region(rect)?;
        let mut out = Heightfield::from_vec(rect.w, rect.h, self.cell_size, data)?;
        out.set_origin(self.sample_to_world(rect.x0, rect.z0));
        Ok(out)
    }

    /// Overwrites the heights of `rect` with `heights` (row-major, `rect.w * rect.h` values)
    /// and marks `rect` dirty. Refuses a rectangle outside the grid, a wrong length and
    /// non-finite heights; on error nothing is written.
    pub fn write_region(&mut self, rect: Rect, heights: &[f32]) -> Result<(), HeightfieldError> {
        self.check_rect(rect)?;
        let expected = rect.w * rect.h;
        if heights.len() != expected {
            return Err(HeightfieldError::RegionLength {
                rect,
                expected,
                got: heights.len(),
            });
        }
        if let Some(i) = heights.iter().position(|h| !h.is_finite()) {
            return Err(HeightfieldError::NonFinite {
                x: rect.x0 + i % rect.w,
                z: rect.z0 + i / rect.w,
            });
        }
        if expected == 0 {
            return Ok(());
        }
        for (dz, src) in heights.chunks_exact(rect.w).enumerate() {
            let row = (rect.z0 + dz) * self.width;
            self.data[row + rect.x0..row + rect.x1()].copy_from_slice(src);
        }
        self.dirty.mark(rect);
        Ok(())
    }

    /// Applies the paper's 3x3 Gaussian to every sample of `rect` and marks it dirty.
    ///
    /// Every output reads the heights as they were before the call (neighbours outside
    /// `rect` are read but not changed); at the edges of the grid the neighbour indices are
    /// clamped, so the edge sample stands in for the missing ones.
    pub fn gaussian_3x3(&mut self, rect: Rect) -> Result<(), HeightfieldError> {
        self.filter_3x3(rect, usize::MAX)
    }

    /// Applies the paper's 3x3 Gaussian to the border ring of `rect` only: the samples fewer
    /// than `ring` samples from one of its edges (`ring = 1`: the outermost row and column on
    /// each side). Samples further inside are left bit-identical. Used after splicing a
    /// converted patch into the terrain, to hide the seam. A ring wider than half the
    /// rectangle filters all of it; `ring = 0` filters nothing. Marks `rect` dirty.
    pub fn gaussian_3x3_border(&mut self, rect: Rect, ring: usize) -> Result<(), HeightfieldError> {
        self.filter_3x3(rect, ring)
    }

    fn filter_3x3(&mut self, rect: Rect, ring: usize) -> Result<(), HeightfieldError> {
        self.check_rect(rect)?;
        if rect.is_empty() || ring == 0 {
            return Ok(());
        }
        // Snapshot of the rect with a one-sample halo, clamped at the grid edges.
        let (sw, sh) = (rect.w + 2, rect.h + 2);
        let mut snap = vec![0.0f32; sw * sh];
        for sz in 0..sh {
            let z = rect.z0 as i64 + sz as i64 - 1;
            for sx in 0..sw {
                let x = rect.x0 as i64 + sx as i64 - 1;
                snap[sz * sw + sx] = self.get_clamped(x, z);
            }
        }
        for dz in 0..rect.h {
            let edge_z = dz.min(rect.h - 1 - dz);
            for dx in 0..rect.w {
                let edge = edge_z.min(dx.min(rect.w - 1 - dx));
                if edge >= ring {
                    continue;
                }
                let mut acc = 0.0f32;
                for kz in 0..3 {
                    let srow = (dz + kz) * sw + dx;
                    for kx in 0..3 {
                        acc += GAUSSIAN_3X3[kz * 3 + kx] * snap[srow + kx];
                    }
                }
                self.data[(rect.z0 + dz) * self.width + rect.x0 + dx] = acc / 16.0;
            }
        }
        self.dirty.mark(rect);
        Ok(())
    }

    /// Volume (cubic metres) of the terrain above `datum` over the whole grid; see
    /// [`Heightfield::region_volume`] for the rule.
    pub fn volume_above(&self, datum: f32) -> f64 {
        self.region_volume(self.full_rect(), datum)
            .expect("the full rectangle lies inside the grid")
    }

    /// Volume (cubic metres) above `datum` over the area spanned by the samples of `rect`.
    ///
    /// Trapezoidal rule over the cells between the samples: each sample contributes
    /// `max(h - datum, 0) * cell_size^2` weighted 1 inside, 1/2 on an edge and 1/4 at a
    /// corner of `rect`, so the area covered is `(w - 1) x (h - 1)` cells (a rect one sample
    /// wide covers none). The result is exact for surfaces bilinear within each cell lying
    /// wholly above the datum; cells crossing the datum are slightly over-counted. Summed in
    /// `f64`.
    pub fn region_volume(&self, rect: Rect, datum: f32) -> Result<f64, HeightfieldError> {
        self.check_rect(rect)?;
        if rect.w < 2 || rect.h < 2 {
            return Ok(0.0);
        }
        let datum = f64::from(datum);
        let weight = |i: usize, n: usize| if i == 0 || i == n - 1 { 0.5 } else { 1.0 };
        let mut total = 0.0f64;
        for dz in 0..rect.h {
            let row = (rect.z0 + dz) * self.width + rect.x0;
            let mut row_sum = 0.0f64;
            for dx in 0..rect.w {
                let above = (f64::from(self.data[row + dx]) - datum).max(0.0);
                row_sum += weight(dx, rect.w) * above;
            }
            total += weight(dz, rect.h) * row_sum;
        }
        let c = f64::from(self.cell_size);
        Ok(total * c * c)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn ramp(w: usize, d: usize) -> Heightfield {
        let data = (0..w * d).map(|i| i as f32).collect();
        Heightfield::from_vec(w, d, 1.0, data).unwrap()
    }

    #[test]
    fn read_write_round_trip_and_refusals() {
        let mut hf = ramp(8, 6);
        hf.take_dirty();
        let r = Rect {
            x0: 2,
            z0: 1,
            w: 3,
            h: 2,
        };
        assert_eq!(
            hf.read_region(r).unwrap(),
            vec![10.0, 11.0, 12.0, 18.0, 19.0, 20.0]
        );
        hf.write_region(r, &[1.0; 6]).unwrap();
        assert_eq!(hf.get(2, 1), 1.0);
        assert_eq!(hf.get(5, 1), 13.0);
        assert_eq!(hf.take_dirty(), vec![r]);
        let outside = Rect {
            x0: 6,
            z0: 0,
            w: 3,
            h: 1,
        };
        assert!(matches!(
            hf.read_region(outside),
            Err(HeightfieldError::RegionOutside(..))
        ));
        assert!(matches!(
            hf.write_region(outside, &[0.0; 3]),
            Err(HeightfieldError::RegionOutside(..))
        ));
        let huge = Rect {
            x0: usize::MAX,
            z0: 0,
            w: 2,
            h: 1,
        };
        assert!(hf.check_rect(huge).is_err());
        assert!(matches!(
            hf.write_region(r, &[0.0; 5]),
            Err(HeightfieldError::RegionLength {
                expected: 6,
                got: 5,
                ..
            })
        ));
        let mut bad = [0.0; 6];
        bad[4] = f32::NAN;
        assert!(matches!(
            hf.write_region(r, &bad),
            Err(HeightfieldError::NonFinite { x: 3, z: 2 })
        ));
        assert_eq!(
            hf.get(3, 2),
            1.0,
            "a refused write leaves the grid untouched"
        );
        assert!(!hf.has_dirty(), "refused writes mark nothing");
    }

    #[test]
    fn gaussian_of_a_spike() {
        let mut hf = Heightfield::new(5, 5, 1.0).unwrap();
        hf.set(2, 2, 16.0);
        hf.gaussian_3x3(hf.full_rect()).unwrap();
        assert_eq!(hf.get(2, 2), 4.0);
        assert_eq!(hf.get(1, 2), 2.0);
        assert_eq!(hf.get(1, 1), 1.0);
        assert_eq!(hf.get(0, 0), 0.0);
        assert!((hf.volume_above(-1.0) - (16.0 + 16.0)).abs() < 1e-9);
    }
}
