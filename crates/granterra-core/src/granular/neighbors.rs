//! Verlet neighbour lists with a skin: the contact candidates of every particle, rebuilt only
//! when some particle has moved more than half the skin since the last build.
//!
//! A list holds, for each particle, the particles of other bodies closer than a diameter plus
//! [`SKIN`] when it was built, found with a counting-sort grid of cells `1 + SKIN` wide (the
//! stages of [`super::grid`]). While no particle has moved more than `SKIN / 2` from where it
//! was at the build, two particles now closer than a diameter were closer than `1 + SKIN`
//! then, so the list still holds every contact. The substep checks the largest displacement
//! (an order-independent maximum) and rebuilds when needed; contact history is keyed by
//! partner particle id, so it carries across rebuilds untouched.
//!
//! Everything is deterministic: the lists are built per chunk of [`LIST_CHUNK`] particles,
//! each particle's neighbours in the grid's stable sorted order, whatever the thread count.

use glam::{Vec3, Vec4};
use rayon::prelude::*;

use super::grid::{self, GridParams};
use super::kernels::SORTED_PAD;

/// Skin of the lists, sim units (particle diameters); LAMMPS's bed uses `neighbor 0.2 bin`.
pub const SKIN: f32 = 0.2;
/// Particles per list chunk (and per parallel work item of the listed contact pass).
pub const LIST_CHUNK: usize = super::kernels::PARTICLE_CHUNK;

/// Neighbours per particle the lists are reserved for at creation (a settled bed of granules
/// has about a dozen other-body particles within `1 + skin` of each particle).
pub const LIST_RESERVE: usize = 24;
/// Margin (sim units) taken off the half skin in the displacement test, far above the f32
/// rounding of distances in a patch, so a contact is never missed by rounding.
const ROUNDING_MARGIN: f32 = 1.0e-3;

/// The lists of one chunk of particles: particle `base + k` has neighbours
/// `index[start[k] .. start[k + 1]]`.
#[derive(Debug, Clone, Default)]
struct ChunkList {
    start: Vec<u32>,
    index: Vec<u32>,
}

/// Verlet neighbour lists of all particles of a sim, with their build grid and scratch (no
/// allocation after the first builds at a given size).
#[derive(Debug, Clone)]
pub struct NeighbourList {
    skin: f32,
    grid: GridParams,
    /// The sim's contact grid (cells one diameter wide), whose sorted order the contact pass
    /// follows, and the cell of every particle in it as of the last update.
    fine: GridParams,
    cell: Vec<u32>,
    cell_count: Vec<u32>,
    cell_start: Vec<u32>,
    cursor: Vec<u32>,
    particle_cell: Vec<u32>,
    sorted_index: Vec<u32>,
    sorted_x: Vec<f32>,
    sorted_y: Vec<f32>,
    sorted_z: Vec<f32>,
    sorted_b: Vec<f32>,
    chunks: Vec<ChunkList>,
    /// Positions at the last build.
    reference: Vec<Vec4>,
    built: bool,
    builds: u64,
    /// Largest squared displacement since the build, with [`Self::cells`] current, when the
    /// last particle update computed them ([`Self::particle_update`]); `None` otherwise.
    pending: Option<f32>,
}

impl NeighbourList {
    /// Empty lists for up to `particle_capacity` particles in `[min, max]` (sim units;
    /// particles outside are clamped into the border cells, as in [`super::grid`]), with a
    /// skin of `skin` diameters. The lists are reserved at creation for [`LIST_RESERVE`]
    /// neighbours per particle, so a sim's memory does not follow its packing; a chunk whose
    /// particles have more grows (nothing is dropped).
    pub fn new(min: Vec3, max: Vec3, skin: f32, particle_capacity: usize) -> Self {
        let grid = GridParams::covering_cells(min, max, 1.0 + skin);
        let cells = grid.cell_count();
        let chunks = (0..particle_capacity.div_ceil(LIST_CHUNK))
            .map(|c| {
                let n = LIST_CHUNK.min(particle_capacity - c * LIST_CHUNK);
                ChunkList {
                    start: Vec::with_capacity(n + 1),
                    index: Vec::with_capacity(n * LIST_RESERVE),
                }
            })
            .collect();
        Self {
            skin,
            grid,
            fine: GridParams::covering(min, max),
            cell: Vec::new(),
            cell_count: vec![0; cells],
            cell_start: vec![0; cells + 1],
            cursor: vec![0; cells],
            particle_cell: Vec::new(),
            sorted_index: Vec::new(),
            sorted_x: Vec::new(),
            sorted_y: Vec::new(),
            sorted_z: Vec::new(),
            sorted_b: Vec::new(),
            chunks,
            reference: Vec::new(),
            built: false,
            builds: 0,
            pending: None,
        }
    }

    /// The skin, sim units.
    pub fn skin(&self) -> f32 {
        self.skin
    }

    /// The build grid (cells `1 + skin` wide).
    pub fn grid(&self) -> &GridParams {
        &self.grid
    }

    /// Number of builds so far.
    pub fn builds(&self) -> u64 {
        self.builds
    }

    /// Particles per chunk of [`Self::neighbours`]' storage.
    pub fn chunk(&self) -> usize {
        LIST_CHUNK
    }

    /// Forgets the lists (the next [`Self::update`] rebuilds).
    pub fn invalidate(&mut self) {
        self.built = false;
        self.pending = None;
    }

    /// Forgets the displacement computed by [`Self::particle_update`] (positions may have been
    /// changed from outside since): the next [`Self::update`] measures it again.
    pub fn forget_motion(&mut self) {
        self.pending = None;
    }

    /// [`super::kernels::particle_update`] (the same expressions, so bit-identical positions
    /// and velocities) fused with the next [`Self::update`]'s pass: the contact-grid cell and
    /// the displacement since the build of every particle, kept for that update.
    pub fn particle_update(
        &mut self,
        particle_body: &[u32],
        offset: &[Vec3],
        body_pos: &[Vec3],
        orientation: &[glam::Quat],
        velocity: &[Vec3],
        omega: &[Vec3],
        positions: &mut [Vec4],
        velocities: &mut [Vec4],
    ) {
        const CHUNK: usize = super::kernels::PARTICLE_CHUNK;
        let n = positions.len();
        self.cell.resize(n, 0);
        let fine = self.fine;
        let tracked = self.built && self.reference.len() == n;
        let reference = &self.reference;
        let max_d2 = positions
            .par_chunks_mut(CHUNK)
            .zip(velocities.par_chunks_mut(CHUNK))
            .zip(self.cell.par_chunks_mut(CHUNK))
            .enumerate()
            .map(|(chunk, ((xs, vs), cs))| {
                let base = chunk * CHUNK;
                let mut m = 0.0f32;
                for k in 0..xs.len() {
                    let p = base + k;
                    let b = particle_body[p] as usize;
                    let r = orientation[b] * offset[p];
                    xs[k] = (body_pos[b] + r).extend(b as f32);
                    vs[k] = (velocity[b] + omega[b].cross(r)).extend(0.0);
                    cs[k] = fine.cell_index(fine.cell_coords(xs[k]));
                    if tracked {
                        let d2 = (xs[k].truncate() - reference[p].truncate()).length_squared();
                        m = if d2.is_nan() {
                            f32::INFINITY
                        } else {
                            m.max(d2)
                        };
                    }
                }
                m
            })
            .reduce(|| 0.0, f32::max);
        self.pending = tracked.then_some(max_d2);
    }

    /// Neighbours of particle `i` (particle ids, in the grid's sorted order at the build).
    #[inline]
    pub fn neighbours(&self, i: usize) -> &[u32] {
        let c = &self.chunks[i / LIST_CHUNK];
        let k = i % LIST_CHUNK;
        &c.index[c.start[k] as usize..c.start[k + 1] as usize]
    }

    /// Largest squared displacement of any particle since the last build (`+inf` for a
    /// non-finite position). An order-independent maximum, so deterministic.
    pub fn max_displacement2(&self, positions: &[Vec4]) -> f32 {
        const CHUNK: usize = 4096;
        positions
            .par_chunks(CHUNK)
            .zip(self.reference.par_chunks(CHUNK))
            .map(|(p, r)| {
                let mut m = 0.0f32;
                for (a, b) in p.iter().zip(r) {
                    let d2 = (a.truncate() - b.truncate()).length_squared();
                    // NaN would vanish in `max`: count it as an infinite move.
                    m = if d2.is_nan() {
                        f32::INFINITY
                    } else {
                        m.max(d2)
                    };
                }
                m
            })
            .reduce(|| 0.0, f32::max)
    }

    /// Whether the lists must be rebuilt for these positions: never built, another particle
    /// count, or some particle moved more than half the skin (less a rounding margin).
    pub fn needs_rebuild(&self, positions: &[Vec4]) -> bool {
        if !self.built || positions.len() != self.reference.len() {
            return true;
        }
        let half = (0.5 * self.skin - ROUNDING_MARGIN).max(0.0);
        // Written so that a NaN maximum also rebuilds.
        !(self.max_displacement2(positions) <= half * half)
    }

    /// The cell of every particle in the contact grid (cells one diameter wide, as
    /// [`GridParams::covering`] the same bounds), as of the last [`Self::update`].
    pub fn cells(&self) -> &[u32] {
        &self.cell
    }

    /// Brings the lists up to date for `positions`: the contact-grid cell of every particle
    /// (see [`Self::cells`]) and, in the same pass, the largest displacement since the last
    /// build; rebuilds if [`Self::needs_rebuild`] would say so. Returns whether it rebuilt.
    pub fn update(&mut self, positions: &[Vec4]) -> bool {
        const CHUNK: usize = 4096;
        let n = positions.len();
        self.cell.resize(n, 0);
        let fine = self.fine;
        let stale = !self.built || n != self.reference.len();
        if let Some(max_d2) = self
            .pending
            .take()
            .filter(|_| !stale && self.cell.len() == n)
        {
            let half = (0.5 * self.skin - ROUNDING_MARGIN).max(0.0);
            let rebuild = !(max_d2 <= half * half);
            if rebuild {
                self.build(positions);
            }
            return rebuild;
        }
        let cells = self
            .cell
            .par_chunks_mut(CHUNK)
            .zip(positions.par_chunks(CHUNK));
        let rebuild = if stale {
            cells.for_each(|(c, p)| {
                for (c, p) in c.iter_mut().zip(p) {
                    *c = fine.cell_index(fine.cell_coords(*p));
                }
            });
            true
        } else {
            let max_d2 = cells
                .zip(self.reference.par_chunks(CHUNK))
                .map(|((c, p), r)| {
                    let mut m = 0.0f32;
                    for ((c, p), r) in c.iter_mut().zip(p).zip(r) {
                        *c = fine.cell_index(fine.cell_coords(*p));
                        let d2 = (p.truncate() - r.truncate()).length_squared();
                        m = if d2.is_nan() {
                            f32::INFINITY
                        } else {
                            m.max(d2)
                        };
                    }
                    m
                })
                .reduce(|| 0.0, f32::max);
            let half = (0.5 * self.skin - ROUNDING_MARGIN).max(0.0);
            !(max_d2 <= half * half)
        };
        if rebuild {
            self.build(positions);
        }
        rebuild
    }

    /// Builds the lists of `positions` (`w` = body id; [`Self::update`] builds only when
    /// needed and also refreshes [`Self::cells`]): grid clear, count, scan and stable
    /// scatter on the coarse grid, positions gathered into cell order, then every particle
    /// scans the 27 cells around it (chunks in parallel).
    pub fn build(&mut self, positions: &[Vec4]) {
        let n = positions.len();
        self.particle_cell.resize(n, 0);
        self.sorted_index.resize(n, 0);
        grid::grid_clear(&mut self.cell_count);
        grid::grid_count(
            &self.grid,
            positions,
            &mut self.particle_cell,
            &mut self.cell_count,
        );
        grid::prefix_scan(&self.cell_count, &mut self.cell_start);
        grid::grid_scatter(
            &self.particle_cell,
            &self.cell_start,
            &mut self.cursor,
            &mut self.sorted_index,
        );
        for a in [
            &mut self.sorted_x,
            &mut self.sorted_y,
            &mut self.sorted_z,
            &mut self.sorted_b,
        ] {
            a.resize(n + SORTED_PAD, 0.0);
        }
        {
            const CHUNK: usize = 4096;
            for a in [&mut self.sorted_x, &mut self.sorted_y, &mut self.sorted_z] {
                a[n..].fill(1.0e18);
            }
            self.sorted_b[n..].fill(-1.0);
            self.sorted_x[..n]
                .par_chunks_mut(CHUNK)
                .zip(self.sorted_y[..n].par_chunks_mut(CHUNK))
                .zip(self.sorted_z[..n].par_chunks_mut(CHUNK))
                .zip(self.sorted_b[..n].par_chunks_mut(CHUNK))
                .zip(self.sorted_index.par_chunks(CHUNK))
                .for_each(|((((xs, ys), zs), bs), si)| {
                    for (k, &i) in si.iter().enumerate() {
                        let p = positions[i as usize];
                        xs[k] = p.x;
                        ys[k] = p.y;
                        zs[k] = p.z;
                        bs[k] = p.w;
                    }
                });
        }
        let n_chunks = n.div_ceil(LIST_CHUNK);
        if self.chunks.len() < n_chunks {
            self.chunks.resize_with(n_chunks, ChunkList::default);
        }
        let reach = 1.0 + self.skin;
        let reach2 = Vec4::splat(reach * reach);
        let grid = &self.grid;
        let cell_start = &self.cell_start;
        let particle_cell = &self.particle_cell;
        let sorted_index = &self.sorted_index;
        let (sx, sy, sz, sb) = (
            &self.sorted_x[..],
            &self.sorted_y[..],
            &self.sorted_z[..],
            &self.sorted_b[..],
        );
        self.chunks[..n_chunks]
            .par_iter_mut()
            .enumerate()
            .for_each(|(c, list)| {
                let base = c * LIST_CHUNK;
                let end = (base + LIST_CHUNK).min(n);
                list.start.clear();
                list.index.clear();
                list.start.push(0);
                let [nx, ny, nz] = grid.dims;
                for i in base..end {
                    let p = positions[i];
                    let (px, py, pz, pb) = (
                        Vec4::splat(p.x),
                        Vec4::splat(p.y),
                        Vec4::splat(p.z),
                        Vec4::splat(p.w),
                    );
                    let cell = particle_cell[i];
                    let cx = cell % nx;
                    let cy = (cell / nx) % ny;
                    let cz = cell / (nx * ny);
                    let x0 = cx.saturating_sub(1);
                    let x1 = (cx + 1).min(nx - 1);
                    for z in cz.saturating_sub(1)..=(cz + 1).min(nz - 1) {
                        for y in cy.saturating_sub(1)..=(cy + 1).min(ny - 1) {
                            let row = (z * ny + y) * nx;
                            let lo = cell_start[(row + x0) as usize] as usize;
                            let hi = cell_start[(row + x1 + 1) as usize] as usize;
                            let mut k = lo;
                            while k < hi {
                                let dx = Vec4::from_slice(&sx[k..k + 4]) - px;
                                let dy = Vec4::from_slice(&sy[k..k + 4]) - py;
                                let dz = Vec4::from_slice(&sz[k..k + 4]) - pz;
                                let dd = dx * dx + dy * dy + dz * dz;
                                let other = Vec4::from_slice(&sb[k..k + 4]).cmpne(pb).bitmask();
                                let left = hi - k;
                                let valid = if left >= 4 { 0xF } else { (1u32 << left) - 1 };
                                let mut m = dd.cmplt(reach2).bitmask() & other & valid;
                                while m != 0 {
                                    let lane = m.trailing_zeros() as usize;
                                    list.index.push(sorted_index[k + lane]);
                                    m &= m - 1;
                                }
                                k += 4;
                            }
                        }
                    }
                    list.start.push(list.index.len() as u32);
                }
            });
        let fine = self.fine;
        self.cell.resize(n, 0);
        self.cell
            .par_chunks_mut(4096)
            .zip(positions.par_chunks(4096))
            .for_each(|(c, p)| {
                for (c, p) in c.iter_mut().zip(p) {
                    *c = fine.cell_index(fine.cell_coords(*p));
                }
            });
        self.reference.clear();
        self.reference.extend_from_slice(positions);
        self.built = true;
        self.builds += 1;
        self.pending = None;
    }

    /// Bytes of the neighbour indices as allocated now.
    pub fn list_bytes(&self) -> usize {
        self.chunks.iter().map(|c| 4 * c.index.capacity()).sum()
    }
}
