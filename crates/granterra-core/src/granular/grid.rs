//! Uniform neighbour grid built by counting sort: `grid_clear`, `grid_count`, `prefix_scan`,
//! `grid_scatter`, `grid_reorder`.
//!
//! Cells are one particle diameter wide and cover the patch volume; cell `(x, y, z)` has index
//! `(z * ny + y) * nx + x`, so three cells along x are one contiguous range of the sorted
//! particle list. A particle outside the grid volume is **clamped into the border cell** along
//! each axis it leaves: clamping is monotone and non-expanding, so two particles closer than a
//! diameter always land in the same or neighbouring cells and their contact is still found.
//! Nothing is dropped; a crowded border cell only costs time. The scatter is stable (particle
//! index order within a cell), which fixes the order in which contacts are summed.

use glam::{Vec3, Vec4};

/// Grid geometry: origin (sim units) of cell (0, 0, 0) and the number of cells per axis.
///
/// Keep in sync with the GPU backend's uniform of the same name.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, bytemuck::Pod, bytemuck::Zeroable)]
pub struct GridParams {
    /// Lower corner of the grid, sim units.
    pub origin: [f32; 3],
    /// Cell edge (one particle diameter).
    pub cell_size: f32,
    /// Cells along x, y, z.
    pub dims: [u32; 3],
    /// Padding to 32 bytes.
    pub _pad: u32,
}

impl GridParams {
    /// A grid of unit cells covering `[min, max]` (sim units), at least one cell per axis.
    pub fn covering(min: Vec3, max: Vec3) -> Self {
        let ext = (max - min).max(Vec3::ZERO);
        let dims = [
            (ext.x.ceil() as u32).max(1),
            (ext.y.ceil() as u32).max(1),
            (ext.z.ceil() as u32).max(1),
        ];
        Self {
            origin: min.to_array(),
            cell_size: 1.0,
            dims,
            _pad: 0,
        }
    }
    /// A grid of cells `cell` wide covering `[min, max]` (sim units), at least one cell per
    /// axis (the neighbour lists' build grid, cells one diameter plus the skin wide).
    pub fn covering_cells(min: Vec3, max: Vec3, cell: f32) -> Self {
        let ext = ((max - min) / cell).max(Vec3::ZERO);
        Self {
            origin: min.to_array(),
            cell_size: cell,
            dims: [
                (ext.x.ceil() as u32).max(1),
                (ext.y.ceil() as u32).max(1),
                (ext.z.ceil() as u32).max(1),
            ],
            _pad: 0,
        }
    }
    /// Number of cells.
    pub fn cell_count(&self) -> usize {
        self.dims[0] as usize * self.dims[1] as usize * self.dims[2] as usize
    }
    /// Clamped cell coordinates of a position.
    #[inline]
    pub fn cell_coords(&self, p: Vec4) -> [u32; 3] {
        let inv = 1.0 / self.cell_size;
        let c = |v: f32, o: f32, n: u32| -> u32 {
            // `as u32` truncates and saturates: equal to `floor(.).max(0)` for every input
            // (negatives and NaN map to 0; NaN is caught by the fault detector anyway), without
            // a libm `floorf` call.
            (((v - o) * inv) as u32).min(n - 1)
        };
        [
            c(p.x, self.origin[0], self.dims[0]),
            c(p.y, self.origin[1], self.dims[1]),
            c(p.z, self.origin[2], self.dims[2]),
        ]
    }
    /// Index of a cell.
    #[inline]
    pub fn cell_index(&self, c: [u32; 3]) -> u32 {
        (c[2] * self.dims[1] + c[1]) * self.dims[0] + c[0]
    }
}

/// Stage 1: zero the per-cell counters.
pub fn grid_clear(cell_count: &mut [u32]) {
    cell_count.fill(0);
}

/// Stage 2: the cell of every particle (`particle_cell`) and the number of particles per cell.
pub fn grid_count(
    grid: &GridParams,
    positions: &[Vec4],
    particle_cell: &mut [u32],
    cell_count: &mut [u32],
) {
    for (p, pc) in positions.iter().zip(particle_cell.iter_mut()) {
        let c = grid.cell_index(grid.cell_coords(*p));
        *pc = c;
        cell_count[c as usize] += 1;
    }
}

/// Stage 3: exclusive prefix sum, `cell_start[c] = sum of counts before c`;
/// `cell_start` has one more entry than `cell_count`, holding the total.
pub fn prefix_scan(cell_count: &[u32], cell_start: &mut [u32]) {
    let mut acc = 0u32;
    for (c, s) in cell_count.iter().zip(cell_start.iter_mut()) {
        *s = acc;
        acc += c;
    }
    cell_start[cell_count.len()] = acc;
}

/// Stage 4: stable scatter of particle indices into cell order (`sorted_index`); `cursor` is
/// scratch of one entry per cell.
pub fn grid_scatter(
    particle_cell: &[u32],
    cell_start: &[u32],
    cursor: &mut [u32],
    sorted_index: &mut [u32],
) {
    let n = cursor.len();
    cursor.copy_from_slice(&cell_start[..n]);
    for (i, &c) in particle_cell.iter().enumerate() {
        let slot = &mut cursor[c as usize];
        sorted_index[*slot as usize] = i as u32;
        *slot += 1;
    }
}

/// Stage 5: copy positions (as four arrays x, y, z, body id, padded with
/// [`super::kernels::SORTED_PAD`] far-away entries) and velocities into cell order for the
/// contact search.
pub fn grid_reorder(
    sorted_index: &[u32],
    positions: &[Vec4],
    velocities: &[Vec4],
    sorted_x: &mut [f32],
    sorted_y: &mut [f32],
    sorted_z: &mut [f32],
    sorted_b: &mut [f32],
    sorted_vel: &mut [Vec4],
) {
    use rayon::prelude::*;
    const CHUNK: usize = 4096;
    let n = sorted_index.len();
    for a in [&mut *sorted_x, &mut *sorted_y, &mut *sorted_z] {
        a[n..].fill(1.0e18);
    }
    sorted_b[n..].fill(-1.0);
    sorted_x[..n]
        .par_chunks_mut(CHUNK)
        .zip(sorted_y[..n].par_chunks_mut(CHUNK))
        .zip(sorted_z[..n].par_chunks_mut(CHUNK))
        .zip(sorted_b[..n].par_chunks_mut(CHUNK))
        .zip(sorted_vel.par_chunks_mut(CHUNK))
        .zip(sorted_index.par_chunks(CHUNK))
        .for_each(|(((((xs, ys), zs), bs), vs), si)| {
            for (k, &i) in si.iter().enumerate() {
                let p = positions[i as usize];
                xs[k] = p.x;
                ys[k] = p.y;
                zs[k] = p.z;
                bs[k] = p.w;
                vs[k] = velocities[i as usize];
            }
        });
}
