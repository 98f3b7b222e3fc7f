//! Clipmap geometry on the CPU (Asirvatham & Hoppe, GPU Gems 2 ch. 2): footprints, level
//! origins, trim positions and the per-level draw list.
//!
//! Coordinates: level `l` has grid spacing `s_l = s_0 * 2^l` (`s_0` is the heightfield's cell
//! size). A *grid point* `(i, j)` of level `l` lies at world
//! `(origin_x + i * s_l, origin_z + j * s_l)`, relative to the heightfield's origin, so grid point
//! `(i, j)` of level `l + 1` is grid point `(2i, 2j)` of level `l`. A level is the `n x n` grid
//! points `origin_l + (0..n, 0..n)`; *local* coordinates are relative to `origin_l`.
//!
//! A level is drawn as 12 blocks of `m x m` vertices (`m = (n + 1) / 4`), four ring fix-ups of
//! `m x 3` / `3 x m`, an L-shaped trim of `(2m + 1) x 2` in the interior hole next to the finer
//! level (one of four positions) and a ring of degenerate triangles on its outer boundary. The
//! finest drawn level fills its hole with one `(2m + 1) x (2m + 1)` centre footprint instead of
//! the trim. Each quad is split along its `(0, 0)-(1, 1)` diagonal.

/// Which corner of the interior hole the L-shaped trim occupies.
///
/// The trim is the one-quad-wide L between a level's hole (`2m` quads wide) and the finer level
/// (`2m - 1` quads wide): its column is at the west (low x) or east side, its row at the south
/// (low z) or north side.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum TrimPosition {
    /// Column at low x, row at low z.
    SouthWest,
    /// Column at high x, row at low z.
    SouthEast,
    /// Column at low x, row at high z.
    NorthWest,
    /// Column at high x, row at high z.
    NorthEast,
}

impl TrimPosition {
    /// All four positions.
    pub const ALL: [TrimPosition; 4] = [
        TrimPosition::SouthWest,
        TrimPosition::SouthEast,
        TrimPosition::NorthWest,
        TrimPosition::NorthEast,
    ];

    /// Whether the trim's column is at the west (low x) side of the hole.
    pub fn west(self) -> bool {
        matches!(self, TrimPosition::SouthWest | TrimPosition::NorthWest)
    }

    /// Whether the trim's row is at the south (low z) side of the hole.
    pub fn south(self) -> bool {
        matches!(self, TrimPosition::SouthWest | TrimPosition::SouthEast)
    }

    fn from_sides(west: bool, south: bool) -> Self {
        match (west, south) {
            (true, true) => TrimPosition::SouthWest,
            (false, true) => TrimPosition::SouthEast,
            (true, false) => TrimPosition::NorthWest,
            (false, false) => TrimPosition::NorthEast,
        }
    }
}

/// The kinds of footprint, each one shared vertex/index range drawn with per-instance offsets.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum FootprintKind {
    /// An `m x m` block.
    Block,
    /// A ring fix-up of 3 vertices along x and `m` along z (north and south sides).
    FixupNorthSouth,
    /// A ring fix-up of `m` vertices along x and 3 along z (west and east sides).
    FixupWestEast,
    /// The interior L trim at a position.
    Trim(TrimPosition),
    /// The degenerate triangles on a level's outer boundary (against T-junction cracks).
    DegenerateRing,
    /// The `(2m + 1) x (2m + 1)` fill of the finest level's hole.
    Centre,
}

impl FootprintKind {
    /// All kinds, in the order of [`Footprints::kinds`].
    pub const ALL: [FootprintKind; 9] = [
        FootprintKind::Block,
        FootprintKind::FixupNorthSouth,
        FootprintKind::FixupWestEast,
        FootprintKind::Trim(TrimPosition::SouthWest),
        FootprintKind::Trim(TrimPosition::SouthEast),
        FootprintKind::Trim(TrimPosition::NorthWest),
        FootprintKind::Trim(TrimPosition::NorthEast),
        FootprintKind::DegenerateRing,
        FootprintKind::Centre,
    ];

    /// Index into [`FootprintKind::ALL`].
    pub fn index(self) -> usize {
        FootprintKind::ALL
            .iter()
            .position(|k| *k == self)
            .unwrap_or(0)
    }
}

/// One footprint: vertices in local grid units and a triangle list.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Footprint {
    /// Vertex positions, local grid units (x, z).
    pub vertices: Vec<[u16; 2]>,
    /// Triangle list, three indices per triangle.
    pub indices: Vec<u32>,
}

impl Footprint {
    /// Number of triangles.
    pub fn triangles(&self) -> usize {
        self.indices.len() / 3
    }

    /// A grid of `w x h` vertices, quads split along the (0, 0)-(1, 1) diagonal.
    fn grid(w: u16, h: u16) -> Self {
        let mut f = Footprint::default();
        for z in 0..h {
            for x in 0..w {
                f.vertices.push([x, z]);
            }
        }
        let w32 = w as u32;
        for z in 0..h.saturating_sub(1) as u32 {
            for x in 0..w.saturating_sub(1) as u32 {
                let a = z * w32 + x;
                let b = a + 1;
                let c = a + w32;
                let d = c + 1;
                f.indices.extend_from_slice(&[a, b, d, a, d, c]);
            }
        }
        f
    }

    /// A footprint made of the given unit quads (lower-left corners), vertices shared.
    fn from_quads(quads: &[[u16; 2]]) -> Self {
        let mut f = Footprint::default();
        let mut index_of = std::collections::HashMap::new();
        let mut vertex = |f: &mut Footprint, p: [u16; 2]| -> u32 {
            *index_of.entry(p).or_insert_with(|| {
                f.vertices.push(p);
                (f.vertices.len() - 1) as u32
            })
        };
        for &[x, z] in quads {
            let a = vertex(&mut f, [x, z]);
            let b = vertex(&mut f, [x + 1, z]);
            let c = vertex(&mut f, [x, z + 1]);
            let d = vertex(&mut f, [x + 1, z + 1]);
            f.indices.extend_from_slice(&[a, b, d, a, d, c]);
        }
        f
    }
}

/// The size parameters of a clipmap: `n` vertices per level side, `m = (n + 1) / 4`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct LevelLayout {
    /// Vertices per level side, `2^k - 1`.
    pub n: u32,
}

impl LevelLayout {
    /// Smallest accepted `n` (15: the transition width `n / 10` must be at least 1).
    pub const MIN_N: u32 = 15;
    /// Largest accepted `n` (1023).
    pub const MAX_N: u32 = 1023;

    /// A layout, if `n` is `2^k - 1` within [`Self::MIN_N`]..=[`Self::MAX_N`].
    pub fn new(n: u32) -> Option<Self> {
        ((Self::MIN_N..=Self::MAX_N).contains(&n) && (n + 1).is_power_of_two())
            .then_some(Self { n })
    }

    /// Block size `m = (n + 1) / 4` (vertices).
    pub fn m(&self) -> u32 {
        (self.n + 1) / 4
    }

    /// Side of the toroidal height texture, `n + 1` texels: the level's `n` grid points plus
    /// one more row and column (so the high edge has a central difference).
    pub fn texture_size(&self) -> u32 {
        self.n + 1
    }

    /// Transition width `w = n / 10` (grid units of the level).
    pub fn transition_width(&self) -> u32 {
        self.n / 10
    }

    /// Local position of block `(i, j)`, `i, j` in `0..4`: `0, m - 1, 2m, 3m - 1`.
    pub fn block_origin(&self, i: u32) -> u32 {
        let m = self.m();
        [0, m - 1, 2 * m, 3 * m - 1][i as usize]
    }

    /// Local position of the interior hole's lower corner (`m - 1`); the hole is `2m` quads.
    pub fn hole_origin(&self) -> u32 {
        self.m() - 1
    }

    /// Builds one footprint.
    pub fn footprint(&self, kind: FootprintKind) -> Footprint {
        let m = self.m() as u16;
        let n = self.n as u16;
        match kind {
            FootprintKind::Block => Footprint::grid(m, m),
            FootprintKind::FixupNorthSouth => Footprint::grid(3, m),
            FootprintKind::FixupWestEast => Footprint::grid(m, 3),
            FootprintKind::Centre => Footprint::grid(2 * m + 1, 2 * m + 1),
            FootprintKind::Trim(pos) => {
                // Local to the hole origin; the hole spans 0..=2m.
                let col = if pos.west() { 0 } else { 2 * m - 1 };
                let row = if pos.south() { 0 } else { 2 * m - 1 };
                let mut quads: Vec<[u16; 2]> = (0..2 * m).map(|z| [col, z]).collect();
                quads.extend((0..2 * m).filter(|&x| x != col).map(|x| [x, row]));
                Footprint::from_quads(&quads)
            }
            FootprintKind::DegenerateRing => {
                // The outer boundary, counter-clockwise, 4 (n - 1) vertices.
                let mut f = Footprint::default();
                let last = n - 1;
                for x in 0..last {
                    f.vertices.push([x, 0]);
                }
                for z in 0..last {
                    f.vertices.push([last, z]);
                }
                for x in (1..=last).rev() {
                    f.vertices.push([x, last]);
                }
                for z in (1..=last).rev() {
                    f.vertices.push([0, z]);
                }
                let count = f.vertices.len() as u32;
                // One zero-area triangle (even, odd, even) per pair of boundary edges.
                for i in (0..count).step_by(2) {
                    f.indices
                        .extend_from_slice(&[i, (i + 1) % count, (i + 2) % count]);
                }
                f
            }
        }
    }

    /// Closed form: vertices of a footprint.
    pub fn footprint_vertices(&self, kind: FootprintKind) -> usize {
        let m = self.m() as usize;
        let n = self.n as usize;
        match kind {
            FootprintKind::Block => m * m,
            FootprintKind::FixupNorthSouth | FootprintKind::FixupWestEast => 3 * m,
            FootprintKind::Trim(_) => 8 * m,
            FootprintKind::DegenerateRing => 4 * (n - 1),
            FootprintKind::Centre => (2 * m + 1) * (2 * m + 1),
        }
    }

    /// Closed form: triangles of a footprint.
    pub fn footprint_triangles(&self, kind: FootprintKind) -> usize {
        let m = self.m() as usize;
        let n = self.n as usize;
        match kind {
            FootprintKind::Block => 2 * (m - 1) * (m - 1),
            FootprintKind::FixupNorthSouth | FootprintKind::FixupWestEast => 4 * (m - 1),
            FootprintKind::Trim(_) => 2 * (4 * m - 1),
            FootprintKind::DegenerateRing => 2 * (n - 1),
            FootprintKind::Centre => 2 * (2 * m) * (2 * m),
        }
    }

    /// Closed form: triangles of a ring level (12 blocks, 4 fix-ups, trim, degenerate ring):
    /// `24 (m-1)^2 + 16 (m-1) + 2 (4m - 1) + 2 (n - 1)`.
    pub fn ring_level_triangles(&self) -> usize {
        let m = self.m() as usize;
        let n = self.n as usize;
        24 * (m - 1) * (m - 1) + 16 * (m - 1) + 2 * (4 * m - 1) + 2 * (n - 1)
    }

    /// Closed form: triangles of the finest drawn level (ring without trim, plus the centre):
    /// `24 (m-1)^2 + 16 (m-1) + 8 m^2 + 2 (n - 1)`.
    pub fn finest_level_triangles(&self) -> usize {
        let m = self.m() as usize;
        let n = self.n as usize;
        24 * (m - 1) * (m - 1) + 16 * (m - 1) + 8 * m * m + 2 * (n - 1)
    }

    /// Level origins (grid units of each level) for a viewer at `viewer` (finest grid units,
    /// relative to the heightfield origin), finest first.
    ///
    /// Level 0 is centred on the viewer, snapped to even grid points (so it lies on level 1's
    /// grid); each coarser origin is the even one of `o_l / 2 - (m - 1)` and `o_l / 2 - m`, which
    /// keeps every level within one of its own grid units of the viewer.
    pub fn level_origins(&self, viewer: [f64; 2], levels: u32) -> Vec<[i64; 2]> {
        let half = ((self.n - 1) / 2) as f64;
        let m = self.m() as i64;
        let mut out = Vec::with_capacity(levels as usize);
        let mut o = [0i64; 2];
        for a in 0..2 {
            o[a] = 2 * ((viewer[a] - half) / 2.0).round() as i64;
        }
        out.push(o);
        for _ in 1..levels {
            let prev = *out.last().unwrap_or(&o);
            let mut next = [0i64; 2];
            for a in 0..2 {
                let half_prev = prev[a] / 2;
                let c = half_prev - (m - 1);
                next[a] = if c % 2 == 0 { c } else { half_prev - m };
            }
            out.push(next);
        }
        out
    }

    /// The trim position of the coarser level given the finer level's origin.
    pub fn trim_position(&self, fine_origin: [i64; 2], coarse_origin: [i64; 2]) -> TrimPosition {
        let m = self.m() as i64;
        // The finer level starts at `m` (trim column at the west) or `m - 1` (column at the east).
        let dx = fine_origin[0] / 2 - coarse_origin[0];
        let dz = fine_origin[1] / 2 - coarse_origin[1];
        TrimPosition::from_sides(dx == m, dz == m)
    }

    /// The footprint instances of one level: `(kind, local offset)`.
    ///
    /// `trim` is the trim position for a ring level, `None` for the finest drawn level (which
    /// gets the centre fill). `degenerate` adds the degenerate ring on the outer boundary.
    pub fn level_instances(
        &self,
        trim: Option<TrimPosition>,
        degenerate: bool,
    ) -> Vec<(FootprintKind, [u32; 2])> {
        let mut v = Vec::with_capacity(20);
        for j in 0..4 {
            for i in 0..4 {
                if (1..3).contains(&i) && (1..3).contains(&j) {
                    continue;
                }
                v.push((
                    FootprintKind::Block,
                    [self.block_origin(i), self.block_origin(j)],
                ));
            }
        }
        let m = self.m();
        let mid = 2 * m - 2;
        let far = 3 * m - 1;
        v.push((FootprintKind::FixupNorthSouth, [mid, 0]));
        v.push((FootprintKind::FixupNorthSouth, [mid, far]));
        v.push((FootprintKind::FixupWestEast, [0, mid]));
        v.push((FootprintKind::FixupWestEast, [far, mid]));
        let hole = self.hole_origin();
        match trim {
            Some(pos) => v.push((FootprintKind::Trim(pos), [hole, hole])),
            None => v.push((FootprintKind::Centre, [hole, hole])),
        }
        if degenerate {
            v.push((FootprintKind::DegenerateRing, [0, 0]));
        }
        v
    }

    /// Local extent (vertices along x and z) of a footprint.
    pub fn footprint_extent(&self, kind: FootprintKind) -> [u32; 2] {
        let m = self.m();
        match kind {
            FootprintKind::Block => [m, m],
            FootprintKind::FixupNorthSouth => [3, m],
            FootprintKind::FixupWestEast => [m, 3],
            FootprintKind::Trim(_) | FootprintKind::Centre => [2 * m + 1, 2 * m + 1],
            FootprintKind::DegenerateRing => [self.n, self.n],
        }
    }
}

/// All footprints of a layout, concatenated into one vertex and one index list.
#[derive(Debug, Clone)]
pub struct Footprints {
    /// The kinds, in the order of [`FootprintKind::ALL`].
    pub kinds: Vec<FootprintKind>,
    /// All vertices (local grid units).
    pub vertices: Vec<[u16; 2]>,
    /// All indices, relative to each footprint's `base_vertex`.
    pub indices: Vec<u32>,
    /// Per kind: `(base_vertex, first_index, index_count)`.
    pub ranges: Vec<(u32, u32, u32)>,
}

impl Footprints {
    /// Builds every footprint of `layout`.
    pub fn new(layout: &LevelLayout) -> Self {
        let mut out = Footprints {
            kinds: FootprintKind::ALL.to_vec(),
            vertices: Vec::new(),
            indices: Vec::new(),
            ranges: Vec::new(),
        };
        for kind in FootprintKind::ALL {
            let f = layout.footprint(kind);
            out.ranges.push((
                out.vertices.len() as u32,
                out.indices.len() as u32,
                f.indices.len() as u32,
            ));
            out.vertices.extend_from_slice(&f.vertices);
            out.indices.extend_from_slice(&f.indices);
        }
        out
    }
}
