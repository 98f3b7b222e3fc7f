//! Heightfield -> granules: columns of granules stacked from the bedrock to the sampled height,
//! a ring of frozen boundary granules, byte-sized chunks for a staged upload.

use std::collections::HashMap;

use glam::{Quat, Vec3};

use super::calibration::Calibration;
use super::patch::{PatchFrame, PatchSpec};
use super::{ConvertError, positive};
use crate::granular::lab::SplitMix64;
use crate::granular::material::{Material, STANDARD_GRAVITY};
use crate::granular::state::{GRANULE_PARTICLES, granule_offsets};
use crate::granular::{Bedrock, BodyInit, SimConfig, UploadChunk};
use crate::heightfield::{Heightfield, Rect};

/// Bytes of one [`GranuleRecord`], the upload payload of a granule.
pub const GRANULE_RECORD_BYTES: usize = std::mem::size_of::<GranuleRecord>();

/// Lowest point of a granule in the reference orientation below its centroid, diameters
/// (a sphere centre at `-1 / (2 sqrt 2)` plus the radius).
const REFERENCE_HALF_EXTENT: f32 = 0.353_553_4 + 0.5;
/// Farthest point of a granule from its centroid in any orientation, diameters
/// (`sqrt(3/8)` plus the radius).
const ANY_HALF_EXTENT: f32 = 0.612_372_4 + 0.5;
/// Depth of the frozen ring's top granule centroids below the surface, diameters. A settled
/// bed's top centroids (the highest in each column) sit 0.35-0.45 d below its rendered
/// surface (4 and 8 d deep); 0.5 is what the round trips measured with the ring placed last
/// (40 d flat patch on 1 m cells: 0.85 gave -2.19% volume, 0.6 -0.92%, 0.5 -0.33%; 5 m
/// patch on 0.25 m cells: 0.85 -0.58%, 0.5 +0.77%; tests/convert_calibrate.rs
/// `measure_edge_band`).
const RING_TOP_BELOW_SURFACE: f32 = 0.5;
/// Gap left between a placed granule and the bedrock, diameters.
const FLOOR_GAP: f32 = 0.02;
/// Closest two spheres of different granules may be placed, diameters.
const PLACE_CLEARANCE: f32 = 1.0 + 1e-3;
/// How far a ring granule that cannot be turned clear of the live granules next to it is
/// moved outwards (away from the patch) every 16 orientation draws, diameters.
const RING_PUSH: f32 = 0.05;

/// Which placed granules an overlap check looks at.
#[derive(Clone, Copy, PartialEq, Eq)]
enum Against {
    /// The live ones only (what a ring granule must stay clear of).
    Live,
    /// All of them.
    All,
}

/// One granule as uploaded: centroid (sim units), frozen flag and orientation (x, y, z, w).
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, bytemuck::Pod, bytemuck::Zeroable)]
pub struct GranuleRecord {
    /// Centroid, sim units.
    pub position: [f32; 3],
    /// 1 for a frozen boundary granule, 0 for a live one.
    pub frozen: u32,
    /// Orientation quaternion (x, y, z, w), body to world.
    pub orientation: [f32; 4],
}

impl GranuleRecord {
    /// The granule as a body of the backend trait (at rest).
    pub fn to_body(&self) -> BodyInit {
        BodyInit::Granule {
            position: Vec3::from(self.position),
            orientation: Quat::from_array(self.orientation),
            velocity: Vec3::ZERO,
            frozen: self.frozen != 0,
        }
    }
}

/// A chunk of granules uploaded in one go; the manager sends chunks under a byte budget per
/// frame.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct GranuleChunk {
    /// The granules, in upload order.
    pub granules: Vec<GranuleRecord>,
}

impl GranuleChunk {
    /// Bytes of the chunk's payload (`granules.len() * GRANULE_RECORD_BYTES`).
    pub fn bytes(&self) -> usize {
        self.granules.len() * GRANULE_RECORD_BYTES
    }
    /// The chunk's records as raw bytes (what a GPU upload writes).
    pub fn as_bytes(&self) -> &[u8] {
        bytemuck::cast_slice(&self.granules)
    }
    /// The chunk as an [`UploadChunk`] of the backend trait.
    pub fn to_upload(&self) -> UploadChunk {
        UploadChunk {
            bodies: self.granules.iter().map(GranuleRecord::to_body).collect(),
        }
    }
}

impl From<&GranuleChunk> for UploadChunk {
    fn from(c: &GranuleChunk) -> Self {
        c.to_upload()
    }
}

/// Options of [`to_granules`].
#[derive(Debug, Clone, PartialEq)]
pub struct ToGranulesOptions {
    /// Seed of the jitter and the top granules' orientations (default 0).
    pub seed: u64,
    /// Columns of frozen boundary granules around the patch (default 2).
    pub ring_columns: usize,
    /// Lowest granules of each column that are frozen (default 1): a rough floor of sand that
    /// stays put, so a bed on a slope grips instead of sliding on the smooth bedrock.
    pub frozen_base_layers: usize,
    /// Largest chunk, bytes; at least one granule goes into every chunk (default 64 KiB).
    pub chunk_bytes: usize,
    /// Room above the highest granule in the sim's grid volume, metres, for objects that
    /// enter from above (default 1 m).
    pub headroom_m: f32,
    /// Most granules (live and frozen) a patch may hold (default 2^20).
    pub max_granules: usize,
    /// The packing constants (default: the measured [`Calibration::default`]).
    pub calibration: Calibration,
}

impl Default for ToGranulesOptions {
    fn default() -> Self {
        Self {
            seed: 0,
            ring_columns: 2,
            frozen_base_layers: 1,
            chunk_bytes: 64 * 1024,
            headroom_m: 1.0,
            max_granules: 1 << 20,
            calibration: Calibration::default(),
        }
    }
}

/// A patch converted to granules: the sim frame, the bedrock, the chunks to upload.
#[derive(Debug, Clone)]
pub struct GranulePatch {
    /// The patch converted.
    pub spec: PatchSpec,
    /// Its sim frame (`world = origin_m + s * sim`).
    pub frame: PatchFrame,
    /// The heightfield samples inside the patch (what the conversion back overwrites).
    pub rect: Rect,
    /// Columns of live granules along x and z.
    pub columns: [usize; 2],
    /// Live granules.
    pub live: usize,
    /// Frozen granules: the boundary ring and the frozen base layers.
    pub frozen: usize,
    /// The bedrock surface under the patch and its ring, sim units.
    pub bedrock: Bedrock,
    /// Lower corner of the sim's grid volume, sim units.
    pub bounds_min: Vec3,
    /// Upper corner of the sim's grid volume, sim units.
    pub bounds_max: Vec3,
    /// The granules in upload order (frozen ring first, then the live ones bottom-up), split
    /// under [`ToGranulesOptions::chunk_bytes`].
    pub chunks: Vec<GranuleChunk>,
    /// The settling drag of the patch's simulation (from [`Calibration::settling`]).
    pub settling: crate::granular::material::SettlingDrag,
}

impl GranulePatch {
    /// All granules (live and frozen).
    pub fn granules(&self) -> usize {
        self.live + self.frozen
    }
    /// Particles of all granules.
    pub fn particles(&self) -> usize {
        self.granules() * GRANULE_PARTICLES
    }
    /// Bytes of all chunks.
    pub fn total_bytes(&self) -> usize {
        self.granules() * GRANULE_RECORD_BYTES
    }
    /// A sim configuration that holds exactly this patch (standard gravity, no walls), with
    /// the calibration's settling drag ([`Calibration::settling`]) in place of the material's.
    pub fn sim_config(&self, material: Material) -> SimConfig {
        let material = Material {
            settling: self.settling,
            ..material
        };
        SimConfig {
            body_capacity: self.granules(),
            particle_capacity: self.particles(),
            particle_scale_m: self.frame.scale_m,
            origin_m: self.frame.origin_m,
            gravity_m_s2: Vec3::new(0.0, -STANDARD_GRAVITY, 0.0),
            bounds_min: self.bounds_min,
            bounds_max: self.bounds_max,
            bedrock: self.bedrock.clone(),
            walls: None,
            material,
        }
    }
    /// A sim of this patch ([`Self::sim_config`]) with every chunk uploaded, at rest, ready
    /// to settle.
    pub fn build_sim(
        &self,
        material: Material,
    ) -> Result<crate::granular::GranularSim, ConvertError> {
        let mut sim = crate::granular::GranularSim::new(self.sim_config(material))?;
        for r in self.records() {
            sim.add_granule(
                Vec3::from(r.position),
                Quat::from_array(r.orientation),
                Vec3::ZERO,
                r.frozen != 0,
            )?;
        }
        Ok(sim)
    }
    /// Every granule of every chunk, in upload order.
    pub fn records(&self) -> impl Iterator<Item = &GranuleRecord> {
        self.chunks.iter().flat_map(|c| c.granules.iter())
    }
}

/// Granules already placed, by column (a dense grid of `side` x `side` columns from
/// `(first, first)`), for the overlap checks.
struct Placed {
    first: i64,
    side: i64,
    columns: Vec<Vec<PlacedGranule>>,
}

/// Centroid, orientation and frozen flag of a placed granule.
type PlacedGranule = (Vec3, Quat, bool);

impl Placed {
    fn get(&self, (ix, iz): (i64, i64)) -> Option<&Vec<PlacedGranule>> {
        let (x, z) = (ix - self.first, iz - self.first);
        (x >= 0 && z >= 0 && x < self.side && z < self.side)
            .then(|| &self.columns[(z * self.side + x) as usize])
    }
    fn push(&mut self, (ix, iz): (i64, i64), g: PlacedGranule) {
        let i = (iz - self.first) * self.side + (ix - self.first);
        self.columns[i as usize].push(g);
    }
    /// Whether a granule at `p`, `q` would touch one already placed in the 3 x 3 columns
    /// around `col` (of those `against` names).
    fn overlaps(&self, col: (i64, i64), p: Vec3, q: Quat, against: Against) -> bool {
        let offs = granule_offsets();
        let reach = 2.0 * ANY_HALF_EXTENT;
        for dz in -1..=1 {
            for dx in -1..=1 {
                let Some(list) = self.get((col.0 + dx, col.1 + dz)) else {
                    continue;
                };
                for &(p2, q2, f2) in list {
                    let skip = match against {
                        Against::Live => f2,
                        Against::All => false,
                    };
                    if skip || (p2 - p).length_squared() >= reach * reach {
                        continue;
                    }
                    for o in offs {
                        let a = p + q * o;
                        for o2 in offs {
                            if a.distance_squared(p2 + q2 * o2) < PLACE_CLEARANCE * PLACE_CLEARANCE
                            {
                                return true;
                            }
                        }
                    }
                }
            }
        }
        false
    }
}

/// Converts a square region of the heightfield into granules.
///
/// The patch is divided into columns `calibration.column_spacing` diameters apart (centred in
/// the patch, jittered by the seed). Each column's bedrock is the heightfield, sampled
/// bilinearly at its centre, minus `depth_m`; it receives
/// `granules_per_column_on_slope(depth / s - edge_lift, tan)` granules (`tan` the bedrock's
/// slope there; `edge_lift` the calibration's correction of the `k`-th column band from the
/// ring, 0 farther in), the fractional parts carried from column to column in serpentine
/// order so the volume of any row of columns is exact to within one granule. In each column:
/// the lowest `frozen_base_layers` granules are frozen in the reference orientation, resting on
/// the bedrock (a rough floor that keeps a bed on a slope from sliding); the live granules
/// above them sit in the reference orientation at heights on a lattice shared by all columns
/// (`placing_spacing` apart), where two of neighbouring columns cannot touch whatever the
/// slope; the top granule takes a seeded random orientation, redrawn where it would touch a
/// neighbour. Last, `ring_columns` columns of frozen granules in random orientations continue
/// the lattice around the patch (their bedrock sampled from the heightfield, clamped at its
/// edges), stacked down from the height at which a settled bed's top granules sit, so the
/// ring's surface meets the settled bed's; each ring granule's orientation is redrawn (and the
/// granule moved outwards a little every 16 draws) until it touches no live granule, so the
/// live columns next to the ring keep their lattice heights. The gaps the lattice leaves
/// close when the bed settles.
///
/// Errors: a NaN, infinite, zero or negative number in `spec` or `opts`, a patch outside the
/// heightfield, more granules than `opts.max_granules`.
pub fn to_granules(
    hf: &Heightfield,
    spec: &PatchSpec,
    opts: &ToGranulesOptions,
) -> Result<GranulePatch, ConvertError> {
    spec.validate(hf)?;
    let cal = opts.calibration;
    positive("calibration.column_spacing", cal.column_spacing)?;
    positive("calibration.placing_spacing", cal.placing_spacing)?;
    positive("calibration.volume_per_granule", cal.volume_per_granule)?;
    positive("options.headroom_m", opts.headroom_m)?;
    if !(cal.surface_offset.is_finite()
        && cal.slope_offset.is_finite()
        && cal.jitter.is_finite()
        && cal.jitter >= 0.0)
    {
        return Err(ConvertError::InvalidParameter {
            field: "calibration.surface_offset",
            value: f64::from(cal.surface_offset),
            reason: "surface_offset, slope_offset and jitter must be finite, jitter not negative",
        });
    }
    if let Some(&bad) = cal.edge_lift.iter().find(|l| !l.is_finite()) {
        return Err(ConvertError::InvalidParameter {
            field: "calibration.edge_lift",
            value: f64::from(bad),
            reason: "must be finite",
        });
    }
    if !(cal.settling.rate.is_finite() && cal.settling.rate >= 0.0) {
        return Err(ConvertError::InvalidParameter {
            field: "calibration.settling.rate",
            value: f64::from(cal.settling.rate),
            reason: "must be finite and not negative",
        });
    }
    if opts.chunk_bytes < GRANULE_RECORD_BYTES {
        return Err(ConvertError::InvalidParameter {
            field: "options.chunk_bytes",
            value: opts.chunk_bytes as f64,
            reason: "must hold at least one granule record (32 bytes)",
        });
    }
    let rect = spec.rect(hf)?;
    let s = spec.particle_scale_m;
    let a = cal.column_spacing;
    let size_sim = spec.size_m / s;
    let n_cols = (size_sim / a).floor() as usize;
    if n_cols == 0 {
        return Err(ConvertError::InvalidParameter {
            field: "patch.size_m",
            value: f64::from(spec.size_m),
            reason: "smaller than one column of granules at this particle scale",
        });
    }
    let depth_sim = spec.depth_m / s;
    let per_column = cal.granules_per_column(depth_sim);
    let ring = opts.ring_columns as i64;
    let side = n_cols as f64 + 2.0 * ring as f64;
    let estimate = side * side * f64::from(per_column.ceil() + 1.0);
    if estimate > opts.max_granules as f64 {
        return Err(ConvertError::TooManyGranules {
            requested: estimate.min(usize::MAX as f64) as usize,
            limit: opts.max_granules,
        });
    }

    // The sim frame: origin at the patch's lower corner, at the lowest bedrock around it.
    let lo = spec.min_m();
    let first = 0.5 * (size_sim - (n_cols - 1) as f32 * a);
    let ring_sim = ring as f32 * a + ANY_HALF_EXTENT + 1.0;
    let grid_rect = {
        let c = hf.cell_size();
        let o = hf.origin();
        let (w, d) = (hf.width(), hf.depth());
        let x0 = (((lo[0] - ring_sim * s - o[0]) / c).floor().max(0.0) as usize).min(w - 2);
        let z0 = (((lo[1] - ring_sim * s - o[1]) / c).floor().max(0.0) as usize).min(d - 2);
        let x1 = (((lo[0] + spec.size_m + ring_sim * s - o[0]) / c)
            .ceil()
            .max(0.0) as usize
            + 1)
        .clamp(x0 + 2, w);
        let z1 = (((lo[1] + spec.size_m + ring_sim * s - o[1]) / c)
            .ceil()
            .max(0.0) as usize
            + 1)
        .clamp(z0 + 2, d);
        Rect {
            x0,
            z0,
            w: x1 - x0,
            h: z1 - z0,
        }
    };
    let region = hf.read_region(grid_rect)?;
    let lowest = region.iter().copied().fold(f32::INFINITY, f32::min) - spec.depth_m;
    let highest = region.iter().copied().fold(f32::NEG_INFINITY, f32::max);
    let frame = PatchFrame {
        origin_m: Vec3::new(lo[0], lowest, lo[1]),
        scale_m: s,
    };
    let bedrock = bedrock_grid(hf, grid_rect, &region, &frame, spec.depth_m);

    let mut rng = SplitMix64::new(opts.seed ^ 0x6772_616e_756c_6573);
    // Pass 1: the columns (position, bedrock, granule count), serpentine so that the carried
    // fractions stay local.
    struct Column {
        key: (i64, i64),
        x: f32,
        z: f32,
        bedrock: f32,
        slope: f32,
        n: usize,
        in_patch: bool,
    }
    let mut columns = Vec::new();
    let mut carry = 0.0f32;
    for iz in -ring..n_cols as i64 + ring {
        let serp: Vec<i64> = if (iz + ring) % 2 == 0 {
            (-ring..n_cols as i64 + ring).collect()
        } else {
            (-ring..n_cols as i64 + ring).rev().collect()
        };
        for ix in serp {
            let jx = (rng.next_f32() * 2.0 - 1.0) * cal.jitter;
            let jz = (rng.next_f32() * 2.0 - 1.0) * cal.jitter;
            let cx = first + ix as f32 * a + jx;
            let cz = first + iz as f32 * a + jz;
            let Some((b, gx, gz)) = bedrock.sample(cx, cz) else {
                continue;
            };
            let tan = (gx * gx + gz * gz).sqrt();
            // Live columns next to the ring lose `edge_lift` of their height (band: columns
            // between this one and the ring).
            let last = n_cols as i64 - 1;
            let band = ix.min(iz).min(last - ix).min(last - iz);
            let lift = usize::try_from(band)
                .ok()
                .and_then(|b| cal.edge_lift.get(b))
                .copied()
                .unwrap_or(0.0);
            let v = cal.granules_per_column_on_slope(depth_sim - lift, tan) + carry;
            let n = v.round().max(0.0);
            carry = v - n;
            columns.push(Column {
                key: (ix, iz),
                x: cx,
                z: cz,
                bedrock: b,
                slope: gx.abs() + gz.abs(),
                n: n as usize,
                in_patch: ix >= 0 && iz >= 0 && ix < n_cols as i64 && iz < n_cols as i64,
            });
        }
    }
    let side = n_cols as i64 + 2 * ring;
    let mut placed = Placed {
        first: -ring,
        side,
        columns: vec![Vec::new(); (side * side) as usize],
    };
    let put = |placed: &mut Placed, key, p: Vec3, q: Quat, frozen: bool| {
        placed.push(key, (p, q, frozen));
    };
    let layer = cal.settled_layer();
    // Pass 2: the frozen base, in the reference orientation, resting on the bedrock.
    let lattice = cal.placing_spacing;
    let mut next_y: HashMap<(i64, i64), f32> = HashMap::new();
    for c in columns.iter().filter(|c| c.in_patch && c.n > 0) {
        let floor = granule_floor(&bedrock, c.x, c.z, Quat::IDENTITY) + FLOOR_GAP;
        let n_base = opts.frozen_base_layers.min(c.n.saturating_sub(1));
        let mut y = floor;
        for _ in 0..n_base {
            put(
                &mut placed,
                c.key,
                Vec3::new(c.x, y, c.z),
                Quat::IDENTITY,
                true,
            );
            y += lattice;
        }
        next_y.insert(c.key, y);
    }
    // Pass 3: the live granules below the top, in the reference orientation at heights on a
    // lattice shared by all columns (`placing_spacing` apart): two such granules of
    // neighbouring columns do not touch, whatever the slope, but for the column jitter (two
    // at one height whose columns stand 1.46 d apart, shifted 0.06 d sideways, come within
    // 0.995 d). One that would touch the frozen base or a live granule is lifted a lattice
    // step; it drops back into place when the bed settles. (The ring is placed last.)
    for c in columns.iter().filter(|c| c.in_patch && c.n > 0) {
        let n_base = opts.frozen_base_layers.min(c.n - 1);
        let mut y = (next_y[&c.key] / lattice).ceil() * lattice;
        for _ in n_base..c.n - 1 {
            let mut p = Vec3::new(c.x, y, c.z);
            for _ in 0..8 {
                if !placed.overlaps(c.key, p, Quat::IDENTITY, Against::All) {
                    break;
                }
                p.y += lattice;
            }
            put(&mut placed, c.key, p, Quat::IDENTITY, false);
            y = p.y + lattice;
        }
        next_y.insert(c.key, y - lattice);
    }
    // Pass 4: the top granule of each column in a seeded random orientation, clear of the
    // one below in any orientation; redrawn where it would touch a neighbour, lifted a little
    // every 16 draws.
    for c in columns.iter().filter(|c| c.in_patch && c.n > 0) {
        let below_y = next_y[&c.key];
        let mut p = if c.n == 1 {
            Vec3::new(
                c.x,
                c.bedrock + ANY_HALF_EXTENT * (1.0 + c.slope) + FLOOR_GAP,
                c.z,
            )
        } else {
            let gap = (REFERENCE_HALF_EXTENT + ANY_HALF_EXTENT + FLOOR_GAP).max(lattice);
            Vec3::new(c.x, below_y + gap, c.z)
        };
        let mut q = rng.rotation();
        let mut tries = 0;
        while placed.overlaps(c.key, p, q, Against::All) && tries < 1024 {
            tries += 1;
            q = rng.rotation();
            if tries % 16 == 0 {
                p.y += 0.1;
            }
        }
        let frozen_top = c.n <= opts.frozen_base_layers;
        put(&mut placed, c.key, p, q, frozen_top);
    }
    // Pass 5: the frozen ring, placed last. Each column's top granule sits where a settled
    // bed's top granules do (their centroids `RING_TOP_BELOW_SURFACE` below the surface), the
    // others below it at the settled layer height, down to the bedrock. Each takes a seeded
    // random orientation, redrawn while it would touch a live granule, and is moved outwards
    // by `RING_PUSH` every 16 draws; it may touch frozen granules and the bedrock (their
    // contacts move nothing). Placed first, the ring pushed the live granules next to it up a
    // lattice step wherever they would have touched, and those columns, standing high, hung
    // on the ring as they dropped (docs/STATUS.md, issue 6).
    for c in columns.iter().filter(|c| !c.in_patch) {
        let top = c.bedrock + depth_sim - RING_TOP_BELOW_SURFACE;
        let n = ((top - c.bedrock) / layer).floor().max(0.0) as usize + 1;
        let outwards = |k: i64| {
            if k < 0 {
                -1.0
            } else if k >= n_cols as i64 {
                1.0
            } else {
                0.0
            }
        };
        let out = Vec3::new(outwards(c.key.0), 0.0, outwards(c.key.1)) * RING_PUSH;
        for k in 0..n {
            let mut p = Vec3::new(c.x, top - k as f32 * layer, c.z);
            let mut q = rng.rotation();
            let mut tries = 0;
            while placed.overlaps(c.key, p, q, Against::Live) && tries < 1024 {
                tries += 1;
                q = rng.rotation();
                if tries % 16 == 0 {
                    p += out;
                }
            }
            put(&mut placed, c.key, p, q, true);
        }
    }
    let mut live: Vec<GranuleRecord> = Vec::new();
    let mut frozen: Vec<GranuleRecord> = Vec::new();
    for list in &placed.columns {
        for &(p, q, f) in list {
            if f {
                frozen.push(record(p, q, true));
            } else {
                live.push(record(p, q, false));
            }
        }
    }
    // Deterministic upload order: frozen ring first, then live granules bottom-up.
    let key = |r: &GranuleRecord| (r.position[1], r.position[2], r.position[0]);
    live.sort_by(|x, y| {
        key(x)
            .partial_cmp(&key(y))
            .unwrap_or(std::cmp::Ordering::Equal)
    });
    frozen.sort_by(|x, y| {
        key(x)
            .partial_cmp(&key(y))
            .unwrap_or(std::cmp::Ordering::Equal)
    });
    let total = live.len() + frozen.len();
    if total > opts.max_granules {
        return Err(ConvertError::TooManyGranules {
            requested: total,
            limit: opts.max_granules,
        });
    }
    let top = live
        .iter()
        .chain(&frozen)
        .map(|r| r.position[1])
        .fold((highest - lowest) / s, f32::max);
    let per_chunk = (opts.chunk_bytes / GRANULE_RECORD_BYTES).max(1);
    let (n_live, n_frozen) = (live.len(), frozen.len());
    let all: Vec<GranuleRecord> = frozen.into_iter().chain(live).collect();
    let chunks = all
        .chunks(per_chunk)
        .map(|c| GranuleChunk {
            granules: c.to_vec(),
        })
        .collect();
    let margin = ring_sim + 1.0;
    Ok(GranulePatch {
        spec: *spec,
        frame,
        rect,
        columns: [n_cols, n_cols],
        live: n_live,
        frozen: n_frozen,
        bedrock,
        bounds_min: Vec3::new(-margin, -1.0, -margin),
        bounds_max: Vec3::new(
            size_sim + margin,
            top + ANY_HALF_EXTENT + opts.headroom_m / s,
            size_sim + margin,
        ),
        chunks,
        settling: cal.settling,
    })
}

/// The lowest centroid height at which a granule of orientation `q` at sim (x, z) keeps each
/// sphere clear of the bedrock (sphere centre at least a radius from the local tangent plane).
fn granule_floor(bedrock: &Bedrock, x: f32, z: f32, q: Quat) -> f32 {
    let mut y = f32::NEG_INFINITY;
    for o in granule_offsets() {
        let o = q * o;
        if let Some((h, hx, hz)) = bedrock.sample(x + o.x, z + o.z) {
            // Vertical distance from a plane of slope (hx, hz) to a sphere touching it.
            let lift = 0.5 * (1.0 + hx * hx + hz * hz).sqrt();
            y = y.max(h + lift - o.y);
        }
    }
    y
}

fn record(p: Vec3, q: Quat, frozen: bool) -> GranuleRecord {
    GranuleRecord {
        position: p.to_array(),
        frozen: frozen as u32,
        orientation: q.to_array(),
    }
}

/// The bedrock (heightfield minus the patch depth) over `rect`, in the patch's sim units.
fn bedrock_grid(
    hf: &Heightfield,
    rect: Rect,
    region: &[f32],
    frame: &PatchFrame,
    depth_m: f32,
) -> Bedrock {
    let o = hf.sample_to_world(rect.x0, rect.z0);
    let s = frame.scale_m;
    Bedrock::Grid {
        origin: [(o[0] - frame.origin_m.x) / s, (o[1] - frame.origin_m.z) / s],
        cell: hf.cell_size() / s,
        width: rect.w,
        depth: rect.h,
        heights: region
            .iter()
            .map(|h| (h - depth_m - frame.origin_m.y) / s)
            .collect(),
    }
}
