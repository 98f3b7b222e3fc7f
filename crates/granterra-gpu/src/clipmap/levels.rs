//! The CPU mirror of the clipmap level height textures, and the toroidal update plan.
//!
//! Level `l`'s texture is `T x T` texels (`T = n + 1`) addressed toroidally: grid point
//! `(i, j)` of the level lives in texel `(i mod T, j mod T)`. With the level at origin `o`, the
//! texture holds grid points `o .. o + T` along each axis (the level's `n` points plus one),
//! so every texel has one defined value: the heightfield sample under the grid point,
//! `hf.get_clamped(i * 2^l, j * 2^l)`. Grid points outside the heightfield take the nearest
//! edge sample (clamp to edge). Coarser levels point-sample the heightfield, so an edit of
//! sample `(x, z)` touches exactly the texels whose grid point samples `(x, z)`.
//!
//! [`ClipmapLevelsCpu::update`] moves levels and applies dirty rectangles, and returns the texel
//! regions it rewrote; the GPU renderer uploads exactly those regions from the mirror, so the
//! mirror is what the GPU textures hold.

use granterra_core::heightfield::{Heightfield, Rect};

/// A rectangle of texels of one level (no wrap: `x0 + w <= T`, `z0 + h <= T`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct TexelRegion {
    /// Level index (0 = finest).
    pub level: u32,
    /// First texel along x.
    pub x0: u32,
    /// First texel along z.
    pub z0: u32,
    /// Texels along x.
    pub w: u32,
    /// Texels along z.
    pub h: u32,
}

impl TexelRegion {
    /// Number of texels.
    pub fn texels(&self) -> u64 {
        self.w as u64 * self.h as u64
    }
}

/// What one level texture holds: its origin and `T x T` heights, rows along z.
#[derive(Debug, Clone, PartialEq)]
pub struct LevelTexels {
    /// Origin of the level, grid units of the level.
    pub origin: [i64; 2],
    /// `T * T` heights; texel `(tx, tz)` at `tz * T + tx`.
    pub texels: Vec<f32>,
}

/// The CPU mirror of every level texture.
#[derive(Debug, Clone, PartialEq)]
pub struct ClipmapLevelsCpu {
    tex_size: u32,
    levels: Vec<LevelTexels>,
}

/// The heightfield sample a grid point of `level` takes (clamped to the edge).
#[inline]
pub fn grid_sample(hf: &Heightfield, level: u32, i: i64, j: i64) -> f32 {
    hf.get_clamped(i << level, j << level)
}

/// The texels of one level at `origin`, built from scratch (the reference for updates).
pub fn expected_level_texels(
    hf: &Heightfield,
    level: u32,
    origin: [i64; 2],
    tex_size: u32,
) -> Vec<f32> {
    let t = tex_size as i64;
    let mut out = vec![0.0; (t * t) as usize];
    for j in origin[1]..origin[1] + t {
        let tz = j.rem_euclid(t);
        for i in origin[0]..origin[0] + t {
            let tx = i.rem_euclid(t);
            out[(tz * t + tx) as usize] = grid_sample(hf, level, i, j);
        }
    }
    out
}

/// Splits the grid interval `[g0, g0 + len)` (len <= T) into at most two texel intervals.
fn wrap_interval(g0: i64, len: i64, t: i64) -> [(u32, u32); 2] {
    let start = g0.rem_euclid(t);
    if start + len <= t {
        [(start as u32, len as u32), (0, 0)]
    } else {
        let first = t - start;
        [(start as u32, first as u32), (0, (len - first) as u32)]
    }
}

/// The grid range of level `level` whose samples fall inside `[s0, s1)` of a heightfield axis
/// with `size` samples (point sampling with clamp to edge), as `[i0, i1)`.
fn touched_grid_range(s0: usize, s1: usize, size: usize, level: u32) -> (i64, i64) {
    let step = 1i64 << level;
    let lo = if s0 == 0 {
        i64::MIN / 4
    } else {
        (s0 as i64 + step - 1).div_euclid(step)
    };
    let hi = if s1 >= size {
        i64::MAX / 4
    } else {
        (s1 as i64 + step - 1).div_euclid(step)
    };
    (lo, hi)
}

impl ClipmapLevelsCpu {
    /// Every level built from scratch at `origins` (finest first).
    pub fn new(hf: &Heightfield, tex_size: u32, origins: &[[i64; 2]]) -> Self {
        let levels = origins
            .iter()
            .enumerate()
            .map(|(l, &origin)| LevelTexels {
                origin,
                texels: expected_level_texels(hf, l as u32, origin, tex_size),
            })
            .collect();
        Self { tex_size, levels }
    }

    /// Texture side `T`.
    pub fn tex_size(&self) -> u32 {
        self.tex_size
    }

    /// The levels, finest first.
    pub fn levels(&self) -> &[LevelTexels] {
        &self.levels
    }

    /// The current origins, finest first.
    pub fn origins(&self) -> Vec<[i64; 2]> {
        self.levels.iter().map(|l| l.origin).collect()
    }

    /// Copies a region's heights out, rows along z (`w * h` values).
    pub fn region_data(&self, r: &TexelRegion) -> Vec<f32> {
        let t = self.tex_size as usize;
        let texels = &self.levels[r.level as usize].texels;
        let mut out = Vec::with_capacity(r.texels() as usize);
        for z in r.z0 as usize..(r.z0 + r.h) as usize {
            let row = z * t;
            out.extend_from_slice(&texels[row + r.x0 as usize..row + (r.x0 + r.w) as usize]);
        }
        out
    }

    /// Moves the levels to `origins` (toroidal shift: only the rows and columns that came into
    /// view are rewritten), then rewrites the texels under each dirty rectangle of `hf`
    /// (heightfield sample coordinates) in every level it touches. Returns the rewritten texel
    /// regions in the order written (they may overlap where a new strip meets a dirty rect).
    pub fn update(
        &mut self,
        hf: &Heightfield,
        origins: &[[i64; 2]],
        dirty: &[Rect],
    ) -> Vec<TexelRegion> {
        let mut regions = Vec::new();
        let t = self.tex_size as i64;
        for (l, &new) in origins.iter().enumerate().take(self.levels.len()) {
            let old = self.levels[l].origin;
            if old == new {
                continue;
            }
            self.levels[l].origin = new;
            let dx = new[0] - old[0];
            let dz = new[1] - old[1];
            if dx.abs() >= t || dz.abs() >= t {
                self.write_grid_rect(hf, l as u32, [new[0], new[1]], [t, t], &mut regions);
                continue;
            }
            // Columns that came into view, over the full new z range.
            let (cx0, cw) = if dx > 0 {
                (old[0] + t, dx)
            } else {
                (new[0], -dx)
            };
            if cw > 0 {
                self.write_grid_rect(hf, l as u32, [cx0, new[1]], [cw, t], &mut regions);
            }
            // Rows that came into view, over the columns that were already there.
            let (kx0, kw) = if dx > 0 {
                (new[0], t - dx)
            } else {
                (old[0], t + dx)
            };
            let (rz0, rh) = if dz > 0 {
                (old[1] + t, dz)
            } else {
                (new[1], -dz)
            };
            if rh > 0 && kw > 0 {
                self.write_grid_rect(hf, l as u32, [kx0, rz0], [kw, rh], &mut regions);
            }
        }
        for rect in dirty {
            if rect.is_empty() {
                continue;
            }
            for l in 0..self.levels.len() {
                let o = self.levels[l].origin;
                let (ix0, ix1) = touched_grid_range(rect.x0, rect.x1(), hf.width(), l as u32);
                let (iz0, iz1) = touched_grid_range(rect.z0, rect.z1(), hf.depth(), l as u32);
                let gx0 = ix0.max(o[0]);
                let gx1 = ix1.min(o[0] + t);
                let gz0 = iz0.max(o[1]);
                let gz1 = iz1.min(o[1] + t);
                if gx0 < gx1 && gz0 < gz1 {
                    self.write_grid_rect(
                        hf,
                        l as u32,
                        [gx0, gz0],
                        [gx1 - gx0, gz1 - gz0],
                        &mut regions,
                    );
                }
            }
        }
        regions
    }

    /// Rewrites the grid rectangle `g0 .. g0 + size` (each side <= T) of a level from `hf`.
    fn write_grid_rect(
        &mut self,
        hf: &Heightfield,
        level: u32,
        g0: [i64; 2],
        size: [i64; 2],
        regions: &mut Vec<TexelRegion>,
    ) {
        let t = self.tex_size as i64;
        let xs = wrap_interval(g0[0], size[0], t);
        let zs = wrap_interval(g0[1], size[1], t);
        let texels = &mut self.levels[level as usize].texels;
        for (zi, &(tz0, th)) in zs.iter().enumerate() {
            for (xi, &(tx0, tw)) in xs.iter().enumerate() {
                if tw == 0 || th == 0 {
                    continue;
                }
                // Grid coordinates of this piece's first texel.
                let gx = g0[0] + if xi == 0 { 0 } else { xs[0].1 as i64 };
                let gz = g0[1] + if zi == 0 { 0 } else { zs[0].1 as i64 };
                for dz in 0..th as i64 {
                    let row = (tz0 as i64 + dz) * t;
                    for dx in 0..tw as i64 {
                        texels[(row + tx0 as i64 + dx) as usize] =
                            grid_sample(hf, level, gx + dx, gz + dz);
                    }
                }
                regions.push(TexelRegion {
                    level,
                    x0: tx0,
                    z0: tz0,
                    w: tw,
                    h: th,
                });
            }
        }
    }
}
