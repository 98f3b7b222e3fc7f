//! Signed distance field of a triangle mesh on a regular grid (negative inside).
//!
//! No maintained crate computes a robust SDF of an imperfect mesh, so this is our own, in two
//! independent parts:
//!
//! **Sign (inside/outside)** — [`classify_inside`]. For each of the three axes, every grid line
//! along that axis is intersected with all triangles (each triangle is rasterised onto the
//! lines its projection covers, so the cost is about `triangles + area / spacing²`). Crossings
//! are counted with the triangle's orientation (+1 entering, -1 leaving), which gives the exact
//! winding number of every sample on the line, from the line's start. The point-in-triangle
//! test runs in grid units, where the lines sit at integer coordinates, evaluates each edge
//! function the same way for both triangles sharing the edge, and breaks exact ties by
//! simulation of simplicity (the line is nudged by an infinitesimal, fixed direction), so a
//! line through a shared edge or vertex of a closed mesh counts exactly one crossing there.
//! A closed mesh gives every line a net crossing count of zero; a line whose count is not zero
//! passed through a hole (or flipped faces) and **abstains**. Each sample then takes the
//! majority of the axes that did not abstain (inside where the winding number is non-zero, so
//! overlapping closed parts and inside-out meshes still come out right); a tie, or three
//! abstentions, is settled by the exact generalised winding number (Jacobson et al. 2013,
//! the sum of the triangles' solid angles over 4π) thresholded at |w| >= 0.5 (or, should
//! that cost more than [`WINDING_NUMBER_BUDGET`] solid angles, as for a mesh with large
//! openings, by the majority of the sample's settled neighbours). A small hole
//! therefore misleads only lines that pass through it, and those are outvoted, so the sign is
//! wrong at most in a thin region right at the hole.
//!
//! **Distance** — exact point-to-triangle distances (Ericson's closest-point test) for every
//! sample within a band of [`EXACT_BAND_CELLS`] cells of some triangle, gathered per 8³ block
//! from the triangles whose padded bounding boxes touch the block (in parallel). Beyond the
//! band, [`SignedDistanceField::build`] propagates the closest triangle with eight fast sweeps
//! (as in Batty's SDFGen), which is exact or very nearly so but sequential (about 2 s per
//! million samples on a 2-core machine); [`SignedDistanceField::build_narrow_band`] leaves
//! those samples at the band's distance instead, which is all the particle shell needs.

use super::{MeshError, TriMesh};
use glam::DVec3;
use rayon::prelude::*;

/// The largest sample grid built (samples); more is refused with [`MeshError::GridTooLarge`].
pub const MAX_GRID_SAMPLES: usize = 1 << 25;
/// Samples closer than this many cells to the surface get exact distances.
pub const EXACT_BAND_CELLS: f64 = 2.0;
const BLOCK: usize = 8;

/// A regular grid of sample points: sample `(i, j, k)` sits at `origin + spacing * (i, j, k)`
/// and is stored at index `i + dims[0] * (j + dims[1] * k)`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SampleGrid {
    /// Position of sample `(0, 0, 0)` (metres).
    pub origin: [f64; 3],
    /// Distance between neighbouring samples (metres).
    pub spacing: f64,
    /// Samples along x, y, z.
    pub dims: [usize; 3],
}

impl SampleGrid {
    /// The grid of the given spacing that covers the mesh's bounding box with at least
    /// `padding_cells` samples to spare on every side, centred on the box.
    pub fn around(mesh: &TriMesh, spacing: f32, padding_cells: usize) -> Result<Self, MeshError> {
        if !(spacing.is_finite() && spacing > 0.0) {
            return Err(MeshError::InvalidParameter {
                name: "sample spacing (m)",
                value: spacing,
            });
        }
        let s = f64::from(spacing);
        let (lo, hi) = mesh.bounds();
        let mut dims = [0usize; 3];
        let mut origin = [0.0f64; 3];
        let mut total: f64 = 1.0;
        for a in 0..3 {
            let ext = f64::from(hi[a]) - f64::from(lo[a]);
            let cells = (ext / s).ceil() + 2.0 * padding_cells as f64;
            total *= cells + 1.0;
            dims[a] = if cells < 1e9 {
                cells as usize + 1
            } else {
                usize::MAX / 4
            };
            let centre = 0.5 * (f64::from(hi[a]) + f64::from(lo[a]));
            origin[a] = centre - 0.5 * cells * s;
        }
        if total.is_nan() || total > MAX_GRID_SAMPLES as f64 {
            return Err(MeshError::GridTooLarge {
                dims,
                samples: total.min(usize::MAX as f64) as usize,
                limit: MAX_GRID_SAMPLES,
                spacing_m: spacing,
            });
        }
        Ok(Self {
            origin,
            spacing: s,
            dims,
        })
    }

    /// Number of samples.
    pub fn len(&self) -> usize {
        self.dims[0] * self.dims[1] * self.dims[2]
    }

    /// True when the grid has no samples.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Storage index of sample `(i, j, k)`.
    pub fn index(&self, i: usize, j: usize, k: usize) -> usize {
        i + self.dims[0] * (j + self.dims[1] * k)
    }

    /// Grid coordinates `(i, j, k)` of storage index `idx`.
    pub fn coords(&self, idx: usize) -> [usize; 3] {
        let [nx, ny, _] = self.dims;
        [idx % nx, (idx / nx) % ny, idx / (nx * ny)]
    }

    /// World position (metres) of sample `(i, j, k)`.
    pub fn position(&self, i: usize, j: usize, k: usize) -> [f64; 3] {
        let c = [i, j, k];
        [0, 1, 2].map(|a| self.origin[a] + self.spacing * c[a] as f64)
    }

    /// `p` in grid units (sample `(i, j, k)` is at `(i, j, k)`).
    pub fn to_grid(&self, p: [f32; 3]) -> DVec3 {
        DVec3::new(
            (f64::from(p[0]) - self.origin[0]) / self.spacing,
            (f64::from(p[1]) - self.origin[1]) / self.spacing,
            (f64::from(p[2]) - self.origin[2]) / self.spacing,
        )
    }
}

/// How the inside/outside classification was decided.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct SignStats {
    /// Grid lines cast along x, y, z.
    pub lines: [usize; 3],
    /// Lines along x, y, z whose net crossing count was not zero (they passed through a hole
    /// or flipped faces) and therefore did not vote.
    pub abstained_lines: [usize; 3],
    /// Samples whose vote was tied or empty and were settled by the generalised winding number.
    pub winding_number_samples: usize,
    /// Samples whose vote was tied or empty and took the majority of their settled face
    /// neighbours instead, because the winding numbers would have cost more than
    /// [`WINDING_NUMBER_BUDGET`] (a mesh with large openings).
    pub propagated_samples: usize,
}

/// Most triangle solid angles evaluated for tied samples before falling back to neighbours.
pub const WINDING_NUMBER_BUDGET: f64 = 3e8;

/// Classifies every sample of `grid` as inside (`true`) or outside the mesh; see the module
/// documentation for the method.
pub fn classify_inside(mesh: &TriMesh, grid: &SampleGrid) -> (Vec<bool>, SignStats) {
    classify_inside_within(mesh, grid, WINDING_NUMBER_BUDGET)
}

fn classify_inside_within(
    mesh: &TriMesh,
    grid: &SampleGrid,
    budget: f64,
) -> (Vec<bool>, SignStats) {
    let verts: Vec<DVec3> = mesh.positions.iter().map(|&p| grid.to_grid(p)).collect();
    let tris = &mesh.triangles;
    let ((v0, v1), v2) = rayon::join(
        || {
            rayon::join(
                || axis_votes(&verts, tris, grid, 0),
                || axis_votes(&verts, tris, grid, 1),
            )
        },
        || axis_votes(&verts, tris, grid, 2),
    );
    let mut stats = SignStats {
        lines: [v0.1, v1.1, v2.1],
        abstained_lines: [v0.2, v1.2, v2.2],
        winding_number_samples: 0,
        propagated_samples: 0,
    };
    let (v0, v1, v2) = (v0.0, v1.0, v2.0);
    let mut inside = vec![false; grid.len()];
    let mut ties = Vec::new();
    for idx in 0..grid.len() {
        let sum = i32::from(v0[idx]) + i32::from(v1[idx]) + i32::from(v2[idx]);
        match sum.signum() {
            1 => inside[idx] = true,
            -1 => {}
            _ => ties.push(idx),
        }
    }
    if ties.len() as f64 * tris.len() as f64 > budget {
        stats.propagated_samples = ties.len();
        propagate_ties(grid, &ties, &mut inside);
        return (inside, stats);
    }
    stats.winding_number_samples = ties.len();
    let settled: Vec<bool> = ties
        .par_iter()
        .map(|&idx| {
            let c = grid.coords(idx);
            let p = DVec3::new(c[0] as f64, c[1] as f64, c[2] as f64);
            winding_number(&verts, tris, p).abs() >= 0.5
        })
        .collect();
    for (&idx, v) in ties.iter().zip(settled) {
        inside[idx] = v;
    }
    (inside, stats)
}

/// Settles tied samples breadth-first from the settled ones: each takes the majority of its
/// settled face neighbours (outside on a tie or when none is settled).
fn propagate_ties(grid: &SampleGrid, ties: &[usize], inside: &mut [bool]) {
    let [nx, ny, nz] = grid.dims;
    let mut settled = vec![true; grid.len()];
    for &idx in ties {
        settled[idx] = false;
    }
    let neighbours = |idx: usize| {
        let [i, j, k] = grid.coords(idx);
        let mut out = [usize::MAX; 6];
        if i > 0 {
            out[0] = idx - 1;
        }
        if i + 1 < nx {
            out[1] = idx + 1;
        }
        if j > 0 {
            out[2] = idx - nx;
        }
        if j + 1 < ny {
            out[3] = idx + nx;
        }
        if k > 0 {
            out[4] = idx - nx * ny;
        }
        if k + 1 < nz {
            out[5] = idx + nx * ny;
        }
        out
    };
    let mut queue: std::collections::VecDeque<usize> = ties
        .iter()
        .copied()
        .filter(|&idx| {
            neighbours(idx)
                .iter()
                .any(|&n| n != usize::MAX && settled[n])
        })
        .collect();
    let mut queued = vec![false; grid.len()];
    queue.iter().for_each(|&i| queued[i] = true);
    while let Some(idx) = queue.pop_front() {
        let (mut yes, mut no) = (0, 0);
        for n in neighbours(idx) {
            if n != usize::MAX && settled[n] {
                if inside[n] { yes += 1 } else { no += 1 }
            }
        }
        inside[idx] = yes > no;
        settled[idx] = true;
        for n in neighbours(idx) {
            if n != usize::MAX && !settled[n] && !queued[n] {
                queued[n] = true;
                queue.push_back(n);
            }
        }
    }
}

/// The generalised winding number of the mesh at `p` (all in the same coordinates): the sum of
/// the triangles' signed solid angles over 4π (Van Oosterom & Strackee's formula). It is 1
/// inside a closed outward-oriented mesh, 0 outside, and varies smoothly across holes.
pub fn winding_number(verts: &[DVec3], tris: &[[u32; 3]], p: DVec3) -> f64 {
    let mut sum = 0.0;
    for t in tris {
        let a = verts[t[0] as usize] - p;
        let b = verts[t[1] as usize] - p;
        let c = verts[t[2] as usize] - p;
        let (la, lb, lc) = (a.length(), b.length(), c.length());
        let num = a.dot(b.cross(c));
        let den = la * lb * lc + a.dot(b) * lc + b.dot(c) * la + c.dot(a) * lb;
        if num != 0.0 || den != 0.0 {
            sum += 2.0 * num.atan2(den);
        }
    }
    sum / (4.0 * std::f64::consts::PI)
}

/// Votes of the lines along `axis`: per sample +1 (inside), -1 (outside) or 0 (abstained).
/// Also returns the number of lines and of abstaining lines.
fn axis_votes(
    verts: &[DVec3],
    tris: &[[u32; 3]],
    grid: &SampleGrid,
    axis: usize,
) -> (Vec<i8>, usize, usize) {
    let (b, c) = ((axis + 1) % 3, (axis + 2) % 3);
    let (na, nb, nc) = (grid.dims[axis], grid.dims[b], grid.dims[c]);
    let mut lines: Vec<Vec<(f64, i8)>> = vec![Vec::new(); nb * nc];
    for t in tris {
        let q = t.map(|i| {
            let v = verts[i as usize];
            (v[b], v[c], v[axis])
        });
        let area2 = (q[1].0 - q[0].0) * (q[2].1 - q[0].1) - (q[1].1 - q[0].1) * (q[2].0 - q[0].0);
        if area2 == 0.0 || !area2.is_finite() {
            continue;
        }
        let sign_a = area2 > 0.0;
        // Crossing weight: the triangle's normal along +axis is positive when area2 > 0, so a
        // line running along +axis leaves the solid there.
        let weight: i8 = if sign_a { -1 } else { 1 };
        let umin = q.iter().map(|v| v.0).fold(f64::INFINITY, f64::min);
        let umax = q.iter().map(|v| v.0).fold(f64::NEG_INFINITY, f64::max);
        let vmin = q.iter().map(|v| v.1).fold(f64::INFINITY, f64::min);
        let vmax = q.iter().map(|v| v.1).fold(f64::NEG_INFINITY, f64::max);
        let j0 = umin.ceil().max(0.0) as usize;
        let j1 = umax.floor().min(nb as f64 - 1.0);
        let k0 = vmin.ceil().max(0.0) as usize;
        let k1 = vmax.floor().min(nc as f64 - 1.0);
        if j1 < 0.0 || k1 < 0.0 {
            continue;
        }
        let (j1, k1) = (j1 as usize, k1 as usize);
        for kc in k0..=k1 {
            for jb in j0..=j1 {
                let (pu, pv) = (jb as f64, kc as f64);
                let mut e = [0.0f64; 3];
                let mut inside = true;
                for edge in 0..3 {
                    let (s_id, e_id) = (t[edge], t[(edge + 1) % 3]);
                    let (s, en) = (q[edge], q[(edge + 1) % 3]);
                    // Evaluate from the lower vertex id so both triangles sharing the edge
                    // compute bit-identical values.
                    let (lo, hi, rev) = if s_id <= e_id {
                        (s, en, false)
                    } else {
                        (en, s, true)
                    };
                    let (dx, dy) = (hi.0 - lo.0, hi.1 - lo.1);
                    let val = dx * (pv - lo.1) - dy * (pu - lo.0);
                    let mut sg = if val > 0.0 {
                        1
                    } else if val < 0.0 {
                        -1
                    } else if dy != 0.0 {
                        // Simulation of simplicity: the point moved by (eps, eps^2).
                        if dy < 0.0 { 1 } else { -1 }
                    } else if dx > 0.0 {
                        1
                    } else {
                        -1
                    };
                    let mut v = val;
                    if rev {
                        sg = -sg;
                        v = -v;
                    }
                    if (sg > 0) != sign_a {
                        inside = false;
                        break;
                    }
                    e[edge] = v;
                }
                if !inside {
                    continue;
                }
                let sum = e[0] + e[1] + e[2];
                let pos = if sum != 0.0 {
                    (e[1] * q[0].2 + e[2] * q[1].2 + e[0] * q[2].2) / sum
                } else {
                    (q[0].2 + q[1].2 + q[2].2) / 3.0
                };
                lines[jb + nb * kc].push((pos, weight));
            }
        }
    }
    let mut votes = vec![0i8; grid.len()];
    let mut abstained = 0;
    let mut coords = [0usize; 3];
    for kc in 0..nc {
        for jb in 0..nb {
            let line = &mut lines[jb + nb * kc];
            let net: i32 = line.iter().map(|&(_, w)| i32::from(w)).sum();
            if net != 0 {
                abstained += 1;
                continue;
            }
            line.sort_by(|x, y| x.0.total_cmp(&y.0));
            coords[b] = jb;
            coords[c] = kc;
            let mut winding = 0i32;
            let mut next = 0;
            for ia in 0..na {
                while next < line.len() && line[next].0 < ia as f64 {
                    winding += i32::from(line[next].1);
                    next += 1;
                }
                coords[axis] = ia;
                votes[grid.index(coords[0], coords[1], coords[2])] =
                    if winding != 0 { 1 } else { -1 };
            }
        }
    }
    (votes, nb * nc, abstained)
}

/// A signed distance field sampled on a [`SampleGrid`]: `values` in metres, negative inside.
#[derive(Clone, Debug)]
pub struct SignedDistanceField {
    /// The sample grid.
    pub grid: SampleGrid,
    /// Signed distance of each sample (metres, negative inside). In a narrow-band field,
    /// samples farther than the band hold `±band` (they are at least that far).
    pub values: Vec<f32>,
    /// Inside/outside of each sample, as decided by [`classify_inside`] (a sample lying exactly
    /// on the surface has distance 0 and is still classified).
    pub inside: Vec<bool>,
    /// How the sign was decided.
    pub sign_stats: SignStats,
    /// Width of the band of exact distances (metres).
    pub exact_band_m: f32,
}

impl SignedDistanceField {
    /// The full field at `spacing` (metres) with `padding_cells` of margin: exact distances
    /// near the surface, swept closest-triangle distances elsewhere.
    pub fn build(mesh: &TriMesh, spacing: f32, padding_cells: usize) -> Result<Self, MeshError> {
        let grid = SampleGrid::around(mesh, spacing, padding_cells)?;
        Ok(Self::build_on(mesh, grid, true))
    }

    /// As [`SignedDistanceField::build`], but samples beyond the exact band keep the band's
    /// distance (with the correct sign); cheaper on large grids.
    pub fn build_narrow_band(
        mesh: &TriMesh,
        spacing: f32,
        padding_cells: usize,
    ) -> Result<Self, MeshError> {
        let grid = SampleGrid::around(mesh, spacing, padding_cells)?;
        Ok(Self::build_on(mesh, grid, false))
    }

    /// The field on a given grid; `far_field` selects the sweeps beyond the exact band.
    pub fn build_on(mesh: &TriMesh, grid: SampleGrid, far_field: bool) -> Self {
        let (inside, sign_stats) = classify_inside(mesh, &grid);
        let verts: Vec<DVec3> = mesh.positions.iter().map(|&p| grid.to_grid(p)).collect();
        let (mut dist, mut closest) = narrow_band(&verts, &mesh.triangles, &grid);
        if far_field {
            sweep(&verts, &mesh.triangles, &grid, &mut dist, &mut closest);
        }
        let s = grid.spacing;
        let values = dist
            .iter()
            .zip(&inside)
            .map(|(&d, &ins)| {
                let d = if far_field {
                    d
                } else {
                    d.min(EXACT_BAND_CELLS)
                };
                let d = (d * s) as f32;
                if ins { -d } else { d }
            })
            .collect();
        Self {
            grid,
            values,
            inside,
            sign_stats,
            exact_band_m: (EXACT_BAND_CELLS * s) as f32,
        }
    }

    /// Signed distance at sample `(i, j, k)` (metres).
    pub fn get(&self, i: usize, j: usize, k: usize) -> f32 {
        self.values[self.grid.index(i, j, k)]
    }

    /// Trilinear interpolation of the field at world point `p` (clamped to the grid).
    pub fn sample(&self, p: [f32; 3]) -> f32 {
        let g = self.grid.to_grid(p);
        let mut i0 = [0usize; 3];
        let mut f = [0.0f64; 3];
        for a in 0..3 {
            let max = (self.grid.dims[a] - 1) as f64;
            let x = g[a].clamp(0.0, max);
            let fl = x.floor().min((max - 1.0).max(0.0));
            i0[a] = fl as usize;
            f[a] = x - fl;
        }
        let mut acc = 0.0f64;
        for corner in 0..8usize {
            let mut w = 1.0;
            let mut c = [0usize; 3];
            for a in 0..3 {
                let hi = (corner >> a) & 1;
                c[a] = (i0[a] + hi).min(self.grid.dims[a] - 1);
                w *= if hi == 1 { f[a] } else { 1.0 - f[a] };
            }
            acc += w * f64::from(self.get(c[0], c[1], c[2]));
        }
        acc as f32
    }
}

/// Exact distances (grid units) within the band, `f64::INFINITY` where no triangle is that
/// close, and the closest triangle (or `u32::MAX`).
fn narrow_band(verts: &[DVec3], tris: &[[u32; 3]], grid: &SampleGrid) -> (Vec<f64>, Vec<u32>) {
    let [nx, ny, nz] = grid.dims;
    let nb = [nx, ny, nz].map(|n| n.div_ceil(BLOCK));
    let mut blocks: Vec<Vec<u32>> = vec![Vec::new(); nb[0] * nb[1] * nb[2]];
    let band = EXACT_BAND_CELLS;
    let mut boxes = Vec::with_capacity(tris.len());
    for (ti, t) in tris.iter().enumerate() {
        let [a, b, c] = t.map(|i| verts[i as usize]);
        let lo = a.min(b).min(c) - DVec3::splat(band);
        let hi = a.max(b).max(c) + DVec3::splat(band);
        boxes.push((lo, hi));
        let mut r = [[0usize; 2]; 3];
        let mut empty = false;
        for ax in 0..3 {
            let l = lo[ax].ceil().max(0.0);
            let h = hi[ax].floor().min((grid.dims[ax] - 1) as f64);
            if h < l {
                empty = true;
                break;
            }
            r[ax] = [l as usize / BLOCK, h as usize / BLOCK];
        }
        if empty {
            continue;
        }
        for bz in r[2][0]..=r[2][1] {
            for by in r[1][0]..=r[1][1] {
                for bx in r[0][0]..=r[0][1] {
                    blocks[bx + nb[0] * (by + nb[1] * bz)].push(ti as u32);
                }
            }
        }
    }
    let slab = nx * ny * BLOCK;
    let mut dist = vec![f64::INFINITY; grid.len()];
    let mut closest = vec![u32::MAX; grid.len()];
    dist.par_chunks_mut(slab)
        .zip(closest.par_chunks_mut(slab))
        .enumerate()
        .for_each(|(bz, (dchunk, cchunk))| {
            let z0 = bz * BLOCK;
            let z1 = (z0 + BLOCK).min(nz);
            for by in 0..nb[1] {
                for bx in 0..nb[0] {
                    let list = &blocks[bx + nb[0] * (by + nb[1] * bz)];
                    if list.is_empty() {
                        continue;
                    }
                    let (x0, y0) = (bx * BLOCK, by * BLOCK);
                    let (x1, y1) = ((x0 + BLOCK).min(nx), (y0 + BLOCK).min(ny));
                    for &ti in list {
                        let (lo, hi) = boxes[ti as usize];
                        let t = tris[ti as usize];
                        let [a, b, c] = t.map(|i| verts[i as usize]);
                        for z in z0..z1 {
                            let pz = z as f64;
                            if pz < lo.z || pz > hi.z {
                                continue;
                            }
                            for y in y0..y1 {
                                let py = y as f64;
                                if py < lo.y || py > hi.y {
                                    continue;
                                }
                                for x in x0..x1 {
                                    let px = x as f64;
                                    if px < lo.x || px > hi.x {
                                        continue;
                                    }
                                    let p = DVec3::new(px, py, pz);
                                    let d = p.distance(closest_point_triangle(p, a, b, c));
                                    let li = x + nx * (y + ny * (z - z0));
                                    if d < dchunk[li] {
                                        dchunk[li] = d;
                                        cchunk[li] = ti;
                                    }
                                }
                            }
                        }
                    }
                }
            }
        });
    (dist, closest)
}

/// Eight fast sweeps propagating the closest triangle to samples beyond the exact band.
fn sweep(
    verts: &[DVec3],
    tris: &[[u32; 3]],
    grid: &SampleGrid,
    dist: &mut [f64],
    closest: &mut [u32],
) {
    let [nx, ny, nz] = grid.dims.map(|n| n as isize);
    let exact: Vec<bool> = dist.iter().map(|&d| d <= EXACT_BAND_CELLS).collect();
    // Bounding spheres: a candidate whose sphere is no closer than the current distance is
    // skipped without the exact test.
    let spheres: Vec<(DVec3, f64)> = tris
        .iter()
        .map(|t| {
            let [a, b, c] = t.map(|i| verts[i as usize]);
            let centre = (a + b + c) / 3.0;
            let radius = centre
                .distance(a)
                .max(centre.distance(b))
                .max(centre.distance(c));
            (centre, radius)
        })
        .collect();
    for dir in 0..8 {
        let s = [0, 1, 2].map(|a| if (dir >> a) & 1 == 0 { 1isize } else { -1 });
        let range = |n: isize, st: isize| -> Vec<isize> {
            if st > 0 {
                (0..n).collect()
            } else {
                (0..n).rev().collect()
            }
        };
        let (xs, ys, zs) = (range(nx, s[0]), range(ny, s[1]), range(nz, s[2]));
        for &z in &zs {
            for &y in &ys {
                for &x in &xs {
                    let idx = (x + nx * (y + ny * z)) as usize;
                    if exact[idx] {
                        continue;
                    }
                    let p = DVec3::new(x as f64, y as f64, z as f64);
                    // The already-swept neighbours' closest triangles, each tried once.
                    let mut tried = [u32::MAX; 7];
                    let mut n_tried = 0;
                    for n in 1..8usize {
                        let (qx, qy, qz) = (
                            x - s[0] * (n & 1) as isize,
                            y - s[1] * ((n >> 1) & 1) as isize,
                            z - s[2] * ((n >> 2) & 1) as isize,
                        );
                        if qx < 0 || qy < 0 || qz < 0 || qx >= nx || qy >= ny || qz >= nz {
                            continue;
                        }
                        let t = closest[(qx + nx * (qy + ny * qz)) as usize];
                        if t == u32::MAX || t == closest[idx] || tried[..n_tried].contains(&t) {
                            continue;
                        }
                        tried[n_tried] = t;
                        n_tried += 1;
                        let (centre, radius) = spheres[t as usize];
                        if p.distance(centre) - radius >= dist[idx] {
                            continue;
                        }
                        let [a, b, c] = tris[t as usize].map(|i| verts[i as usize]);
                        let d = p.distance(closest_point_triangle(p, a, b, c));
                        if d < dist[idx] {
                            dist[idx] = d;
                            closest[idx] = t;
                        }
                    }
                }
            }
        }
    }
}

/// The point of triangle `abc` closest to `p` (Ericson, Real-Time Collision Detection, 5.1.5).
pub fn closest_point_triangle(p: DVec3, a: DVec3, b: DVec3, c: DVec3) -> DVec3 {
    let ab = b - a;
    let ac = c - a;
    let ap = p - a;
    let d1 = ab.dot(ap);
    let d2 = ac.dot(ap);
    if d1 <= 0.0 && d2 <= 0.0 {
        return a;
    }
    let bp = p - b;
    let d3 = ab.dot(bp);
    let d4 = ac.dot(bp);
    if d3 >= 0.0 && d4 <= d3 {
        return b;
    }
    let vc = d1 * d4 - d3 * d2;
    if vc <= 0.0 && d1 >= 0.0 && d3 <= 0.0 {
        let v = d1 / (d1 - d3);
        return a + ab * v;
    }
    let cp = p - c;
    let d5 = ab.dot(cp);
    let d6 = ac.dot(cp);
    if d6 >= 0.0 && d5 <= d6 {
        return c;
    }
    let vb = d5 * d2 - d1 * d6;
    if vb <= 0.0 && d2 >= 0.0 && d6 <= 0.0 {
        let w = d2 / (d2 - d6);
        return a + ac * w;
    }
    let va = d3 * d6 - d5 * d4;
    if va <= 0.0 && (d4 - d3) >= 0.0 && (d5 - d6) >= 0.0 {
        let w = (d4 - d3) / ((d4 - d3) + (d5 - d6));
        return b + (c - b) * w;
    }
    let denom = va + vb + vc;
    if denom == 0.0 {
        // Degenerate (zero-area) triangle: nearest of its three edges.
        let cands = [
            closest_on_segment(p, a, b),
            closest_on_segment(p, b, c),
            closest_on_segment(p, c, a),
        ];
        return cands
            .into_iter()
            .min_by(|x, y| p.distance_squared(*x).total_cmp(&p.distance_squared(*y)))
            .unwrap_or(a);
    }
    let v = vb / denom;
    let w = vc / denom;
    a + ab * v + ac * w
}

fn closest_on_segment(p: DVec3, a: DVec3, b: DVec3) -> DVec3 {
    let ab = b - a;
    let l2 = ab.length_squared();
    if l2 == 0.0 {
        return a;
    }
    a + ab * ((p - a).dot(ab) / l2).clamp(0.0, 1.0)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::mesh::uv_sphere;

    #[test]
    fn ties_settle_by_neighbours_when_winding_numbers_are_too_costly() {
        let r = 0.5;
        let mut mesh = uv_sphere(r as f32, 32, 16);
        mesh.triangles.drain(200..216); // a hole of a whole strip segment
        let grid = SampleGrid::around(&mesh, 0.04, 2).unwrap();
        let (exact, s1) = classify_inside_within(&mesh, &grid, f64::INFINITY);
        let (cheap, s2) = classify_inside_within(&mesh, &grid, 0.0);
        assert!(
            s1.winding_number_samples > 0 && s1.propagated_samples == 0,
            "{s1:?}"
        );
        assert_eq!(s2.propagated_samples, s1.winding_number_samples);
        for idx in 0..grid.len() {
            let c = grid.coords(idx);
            let p = DVec3::from(grid.position(c[0], c[1], c[2]));
            let d = p.length() - r;
            if d.abs() > 0.08 {
                assert_eq!(exact[idx], d < 0.0, "winding number sign at {p:?}");
                assert_eq!(cheap[idx], d < 0.0, "propagated sign at {p:?}");
            }
        }
    }
}
