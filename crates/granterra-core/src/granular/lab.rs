//! Laboratory set-ups: blocks of granules (boxes, cylinders) resting on a flat floor or a
//! heightfield, stepped by the CPU stepper, with events and PLY output for the CLI.

use std::io::Write;

use glam::{Quat, Vec3};
use serde::{Deserialize, Serialize};

use super::GranularError;
use super::boundary::{Bedrock, Walls};
use super::material::MaterialSpec;
use super::sim::{FrameStats, GranularSim, SimConfig};
use super::state::{GRANULE_PARTICLES, granule_offsets};
use crate::heightfield::Heightfield;

/// Default most particles of a laboratory sim.
pub const DEFAULT_MAX_PARTICLES: usize = 4_000_000;
/// Lattice spacing of the initial granule packing, particle diameters.
pub const LATTICE_SPACING: f32 = 2.0;
/// Jitter of the lattice positions, diameters (uniform in +-this).
pub const LATTICE_JITTER: f32 = 0.05;

/// A block of granules, as a `[[block]]` entry of a scene.
#[derive(Debug, Clone, PartialEq, Deserialize, Serialize)]
#[serde(tag = "shape", rename_all = "lowercase", deny_unknown_fields)]
pub enum BlockSpec {
    /// An axis-aligned box of granules.
    Box {
        /// Lower corner [x, y, z], metres.
        min: [f32; 3],
        /// Upper corner [x, y, z], metres.
        max: [f32; 3],
        /// Particle diameter, metres (all blocks of a sim share it).
        particle_scale_m: f32,
        /// Height of the block's bottom, metres; when given, the box is moved vertically so
        /// that its bottom is here (default: `min[1]`).
        #[serde(default)]
        base_y_m: Option<f32>,
    },
    /// A vertical cylinder of granules.
    Cylinder {
        /// Axis position [x, z], metres.
        center: [f32; 2],
        /// Radius, metres.
        radius_m: f32,
        /// Height, metres.
        height_m: f32,
        /// Particle diameter, metres (all blocks of a sim share it).
        particle_scale_m: f32,
        /// Height of the block's bottom, metres (default: the ground height at the centre).
        #[serde(default)]
        base_y_m: Option<f32>,
    },
}

impl BlockSpec {
    /// The particle scale of the block.
    pub fn particle_scale_m(&self) -> f32 {
        match self {
            BlockSpec::Box {
                particle_scale_m, ..
            }
            | BlockSpec::Cylinder {
                particle_scale_m, ..
            } => *particle_scale_m,
        }
    }

    /// Horizontal bounds `(min_xz, max_xz)` in metres.
    fn xz_bounds(&self) -> ([f32; 2], [f32; 2]) {
        match self {
            BlockSpec::Box { min, max, .. } => ([min[0], min[2]], [max[0], max[2]]),
            BlockSpec::Cylinder {
                center, radius_m, ..
            } => (
                [center[0] - radius_m, center[1] - radius_m],
                [center[0] + radius_m, center[1] + radius_m],
            ),
        }
    }

    /// Validates the numbers (finite; sizes and scale positive; `max` above `min`), naming
    /// fields as `block[i].<field>`. Whether the block lies on its ground is checked when the
    /// simulation is built.
    pub fn validate(&self, i: usize) -> Result<(), GranularError> {
        let bad = |f: &str, v: f32, reason: &'static str| GranularError::InvalidParameter {
            field: format!("block[{i}].{f}"),
            value: v,
            reason,
        };
        let pos = |f: &str, v: f32| {
            if v.is_finite() && v > 0.0 {
                Ok(())
            } else {
                Err(bad(f, v, "must be positive and finite"))
            }
        };
        let fin = |f: &str, v: f32| {
            if v.is_finite() {
                Ok(())
            } else {
                Err(bad(f, v, "must be finite"))
            }
        };
        match self {
            BlockSpec::Box {
                min,
                max,
                particle_scale_m,
                base_y_m,
            } => {
                for k in 0..3 {
                    fin(&format!("min[{k}]"), min[k])?;
                    fin(&format!("max[{k}]"), max[k])?;
                    if max[k] <= min[k] {
                        return Err(bad(&format!("max[{k}]"), max[k], "must exceed min"));
                    }
                }
                pos("particle_scale_m", *particle_scale_m)?;
                if let Some(b) = base_y_m {
                    fin("base_y_m", *b)?;
                }
            }
            BlockSpec::Cylinder {
                center,
                radius_m,
                height_m,
                particle_scale_m,
                base_y_m,
            } => {
                fin("center[0]", center[0])?;
                fin("center[1]", center[1])?;
                pos("radius_m", *radius_m)?;
                pos("height_m", *height_m)?;
                pos("particle_scale_m", *particle_scale_m)?;
                if let Some(b) = base_y_m {
                    fin("base_y_m", *b)?;
                }
            }
        }
        Ok(())
    }
}

/// The surface a laboratory set-up stands on.
#[derive(Debug, Clone)]
pub enum GroundSurface {
    /// A horizontal floor.
    Flat {
        /// Floor height, metres.
        height_m: f32,
    },
    /// A heightfield (its own origin and cell size place it in the world).
    Heightfield(Heightfield),
}

/// Ground of a laboratory sim: a surface over a horizontal extent, optionally walled in.
#[derive(Debug, Clone)]
pub struct Ground {
    /// The surface.
    pub surface: GroundSurface,
    /// Lower (x, z) of the patch, metres.
    pub min_xz: [f32; 2],
    /// Upper (x, z) of the patch, metres.
    pub max_xz: [f32; 2],
    /// Closes the patch with walls at its horizontal bounds.
    pub walls: bool,
    /// Headroom above the highest block, metres, for the grid volume (default 0: a tenth of
    /// the patch height plus four diameters is always added).
    pub headroom_m: f32,
}

impl Ground {
    /// A flat floor at `height_m` over `[min_xz, max_xz]`, no walls.
    pub fn flat(height_m: f32, min_xz: [f32; 2], max_xz: [f32; 2]) -> Self {
        Self {
            surface: GroundSurface::Flat { height_m },
            min_xz,
            max_xz,
            walls: false,
            headroom_m: 0.0,
        }
    }
    /// A heightfield ground over its whole extent, no walls.
    pub fn heightfield(hf: Heightfield) -> Self {
        let o = hf.origin();
        let e = hf.extent();
        Self {
            min_xz: o,
            max_xz: [o[0] + e[0], o[1] + e[1]],
            surface: GroundSurface::Heightfield(hf),
            walls: false,
            headroom_m: 0.0,
        }
    }
    /// The same ground with walls on or off.
    pub fn with_walls(mut self, walls: bool) -> Self {
        self.walls = walls;
        self
    }
    fn height_at(&self, x: f32, z: f32) -> f32 {
        match &self.surface {
            GroundSurface::Flat { height_m } => *height_m,
            GroundSurface::Heightfield(hf) => {
                let o = hf.origin();
                let c = hf.cell_size();
                let fx = (x - o[0]) / c;
                let fz = (z - o[1]) / c;
                let (ix, iz) = (fx.floor() as i64, fz.floor() as i64);
                let (tx, tz) = (fx - ix as f32, fz - iz as f32);
                let h00 = hf.get_clamped(ix, iz);
                let h10 = hf.get_clamped(ix + 1, iz);
                let h01 = hf.get_clamped(ix, iz + 1);
                let h11 = hf.get_clamped(ix + 1, iz + 1);
                let a = h00 + (h10 - h00) * tx;
                let b = h01 + (h11 - h01) * tx;
                a + (b - a) * tz
            }
        }
    }
    fn min_height(&self) -> f32 {
        match &self.surface {
            GroundSurface::Flat { height_m } => *height_m,
            GroundSurface::Heightfield(hf) => {
                hf.data().iter().copied().fold(f32::INFINITY, f32::min)
            }
        }
    }
}

/// Something that happened in a laboratory sim, one line of `events.jsonl`.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct LabEvent {
    /// Simulated time, seconds.
    pub time_s: f64,
    /// Frame number.
    pub frame: u64,
    /// Patch id (0: a laboratory sim is one patch).
    pub patch: u32,
    /// What happened: `"rest"`, `"wake"` or `"fault"`.
    pub kind: String,
    /// Details (the fault's message; empty otherwise).
    pub detail: String,
}

/// A small deterministic generator (SplitMix64) for lattice jitter and orientations.
#[derive(Debug, Clone)]
pub struct SplitMix64(u64);

impl SplitMix64 {
    /// A generator from a seed.
    pub fn new(seed: u64) -> Self {
        Self(seed)
    }
    /// Next 64 random bits.
    pub fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }
    /// Uniform in [0, 1).
    pub fn next_f32(&mut self) -> f32 {
        (self.next_u64() >> 40) as f32 / (1u64 << 24) as f32
    }
    /// A uniformly random rotation (Shoemake).
    pub fn rotation(&mut self) -> Quat {
        let (u1, u2, u3) = (self.next_f32(), self.next_f32(), self.next_f32());
        let tau = std::f32::consts::TAU;
        let (a, b) = ((1.0 - u1).sqrt(), u1.sqrt());
        Quat::from_xyzw(
            a * (tau * u2).sin(),
            a * (tau * u2).cos(),
            b * (tau * u3).sin(),
            b * (tau * u3).cos(),
        )
        .normalize()
    }
}

/// Granule centroids (sim units) filling a shape: a lattice of spacing [`LATTICE_SPACING`]
/// with seeded jitter and random orientation, the lowest layer just clear of the floor.
/// Orientations are redrawn (up to 64 times) where a granule would overlap an earlier one;
/// a granule that still overlaps keeps the identity orientation, which cannot overlap at this
/// spacing without jitter, and its jitter is dropped.
pub fn fill_lattice(
    inside: impl Fn(Vec3) -> bool,
    min: Vec3,
    max: Vec3,
    rng: &mut SplitMix64,
) -> Vec<(Vec3, Quat)> {
    let a = LATTICE_SPACING;
    let lift = 0.5 + 0.62 + 0.05; // particle radius + centroid-vertex distance + gap
    let nx = ((max.x - min.x - 2.0 * lift) / a).floor().max(-1.0) as i64 + 1;
    let ny = ((max.y - min.y - 2.0 * lift) / a).floor().max(-1.0) as i64 + 1;
    let nz = ((max.z - min.z - 2.0 * lift) / a).floor().max(-1.0) as i64 + 1;
    let mut out: Vec<(Vec3, Quat)> = Vec::new();
    let mut index = std::collections::HashMap::new();
    let offs = granule_offsets();
    for iy in 0..ny.max(0) {
        for iz in 0..nz.max(0) {
            for ix in 0..nx.max(0) {
                let c = min + Vec3::splat(lift) + Vec3::new(ix as f32, iy as f32, iz as f32) * a;
                if !inside(c) {
                    continue;
                }
                let mut jitter = || (rng.next_f32() * 2.0 - 1.0) * LATTICE_JITTER;
                let j = Vec3::new(jitter(), jitter(), jitter());
                let overlaps = |p: Vec3, q: Quat, out: &Vec<(Vec3, Quat)>| {
                    for dz in -1..=1 {
                        for dy in -1..=1 {
                            for dx in -1..=1 {
                                if let Some(&k) = index.get(&(ix + dx, iy + dy, iz + dz)) {
                                    let (p2, q2): (Vec3, Quat) = out[k];
                                    for o in offs {
                                        for o2 in offs {
                                            if (p + q * o).distance(p2 + q2 * o2) < 1.0 + 1e-3 {
                                                return true;
                                            }
                                        }
                                    }
                                }
                            }
                        }
                    }
                    false
                };
                let mut placed = None;
                for _ in 0..64 {
                    let q = rng.rotation();
                    if !overlaps(c + j, q, &out) {
                        placed = Some((c + j, q));
                        break;
                    }
                }
                let g = placed.unwrap_or((c, Quat::IDENTITY));
                index.insert((ix, iy, iz), out.len());
                out.push(g);
            }
        }
    }
    out
}

/// A laboratory simulation: blocks of granules on the ground, one patch.
#[derive(Debug, Clone)]
pub struct LabSim {
    sim: GranularSim,
    events: Vec<LabEvent>,
    was_at_rest: bool,
}

impl LabSim {
    /// Fills the blocks with granules on the ground (see [`LabSim::with_capacity`]) with at most
    /// [`DEFAULT_MAX_PARTICLES`] particles.
    pub fn new(
        blocks: &[BlockSpec],
        material: &MaterialSpec,
        ground: Ground,
        seed: u64,
    ) -> Result<Self, GranularError> {
        Self::with_capacity(blocks, material, ground, seed, DEFAULT_MAX_PARTICLES)
    }

    /// Fills the blocks with granules resting on the ground. Errors: a block with a NaN or
    /// non-positive number, blocks of different particle scales, a block outside the ground,
    /// more than `max_particles` particles, an invalid material — each naming the field.
    pub fn with_capacity(
        blocks: &[BlockSpec],
        material: &MaterialSpec,
        ground: Ground,
        seed: u64,
        max_particles: usize,
    ) -> Result<Self, GranularError> {
        let material = material.resolve()?;
        if blocks.is_empty() {
            return Err(GranularError::InvalidParameter {
                field: "block".into(),
                value: 0.0,
                reason: "at least one block is needed",
            });
        }
        for (i, b) in blocks.iter().enumerate() {
            b.validate(i)?;
        }
        for (k, v) in [
            ("ground.min_xz[0]", ground.min_xz[0]),
            ("ground.min_xz[1]", ground.min_xz[1]),
            ("ground.max_xz[0]", ground.max_xz[0]),
            ("ground.max_xz[1]", ground.max_xz[1]),
        ] {
            if !v.is_finite() {
                return Err(GranularError::InvalidParameter {
                    field: k.into(),
                    value: v,
                    reason: "must be finite",
                });
            }
        }
        if let GroundSurface::Flat { height_m } = ground.surface {
            if !height_m.is_finite() {
                return Err(GranularError::InvalidParameter {
                    field: "ground.height_m".into(),
                    value: height_m,
                    reason: "must be finite",
                });
            }
        }
        let s = blocks[0].particle_scale_m();
        for (i, b) in blocks.iter().enumerate().skip(1) {
            if b.particle_scale_m() != s {
                return Err(GranularError::InvalidParameter {
                    field: format!("block[{i}].particle_scale_m"),
                    value: b.particle_scale_m(),
                    reason: "all blocks of one sim share block[0]'s particle scale",
                });
            }
        }
        // Blocks must lie on the ground.
        for (i, b) in blocks.iter().enumerate() {
            let (lo, hi) = b.xz_bounds();
            if lo[0] < ground.min_xz[0]
                || lo[1] < ground.min_xz[1]
                || hi[0] > ground.max_xz[0]
                || hi[1] > ground.max_xz[1]
            {
                return Err(GranularError::BlockOutside {
                    field: format!("block[{i}]"),
                    reason: format!(
                        "spans x {}..{}, z {}..{} m; the ground covers x {}..{}, z {}..{} m",
                        lo[0],
                        hi[0],
                        lo[1],
                        hi[1],
                        ground.min_xz[0],
                        ground.max_xz[0],
                        ground.min_xz[1],
                        ground.max_xz[1]
                    ),
                });
            }
        }
        let floor = ground.min_height();
        let origin_m = Vec3::new(ground.min_xz[0], floor, ground.min_xz[1]);
        let to_sim = |w: Vec3| (w - origin_m) / s;

        // Fill every block.
        let mut rng = SplitMix64::new(seed);
        let mut granules: Vec<(Vec3, Quat)> = Vec::new();
        let mut top = 0.0f32;
        for (i, b) in blocks.iter().enumerate() {
            let (min_w, max_w, cyl) = match b {
                BlockSpec::Box {
                    min, max, base_y_m, ..
                } => {
                    let (mut lo, mut hi) = (Vec3::from(*min), Vec3::from(*max));
                    if let Some(by) = base_y_m {
                        let h = hi.y - lo.y;
                        lo.y = *by;
                        hi.y = by + h;
                    }
                    (lo, hi, None)
                }
                BlockSpec::Cylinder {
                    center,
                    radius_m,
                    height_m,
                    base_y_m,
                    ..
                } => {
                    let by = base_y_m.unwrap_or_else(|| ground.height_at(center[0], center[1]));
                    (
                        Vec3::new(center[0] - radius_m, by, center[1] - radius_m),
                        Vec3::new(center[0] + radius_m, by + height_m, center[1] + radius_m),
                        Some((Vec3::new(center[0], 0.0, center[1]), *radius_m)),
                    )
                }
            };
            let (smin, smax) = (to_sim(min_w), to_sim(max_w));
            let inside = |c: Vec3| -> bool {
                let w = origin_m + c * s;
                // Above the ground under the granule.
                if w.y - 1.2 * s < ground.height_at(w.x, w.z) {
                    return false;
                }
                match cyl {
                    None => true,
                    Some((ctr, r)) => {
                        let dx = w.x - ctr.x;
                        let dz = w.z - ctr.z;
                        (dx * dx + dz * dz).sqrt() <= r - 1.2 * s
                    }
                }
            };
            let before = granules.len();
            granules.extend(fill_lattice(inside, smin, smax, &mut rng));
            if granules.len() == before {
                return Err(GranularError::InvalidParameter {
                    field: format!("block[{i}]"),
                    value: 0.0,
                    reason: "too small to hold one granule at this particle scale",
                });
            }
            top = top.max(smax.y);
            if granules.len() * GRANULE_PARTICLES > max_particles {
                return Err(GranularError::CapacityExceeded {
                    what: "particles",
                    capacity: max_particles,
                    requested: granules.len() * GRANULE_PARTICLES,
                });
            }
        }
        let ext = Vec3::new(
            (ground.max_xz[0] - ground.min_xz[0]) / s,
            0.0,
            (ground.max_xz[1] - ground.min_xz[1]) / s,
        );
        let ground_top = match &ground.surface {
            GroundSurface::Flat { .. } => 0.0,
            GroundSurface::Heightfield(hf) => {
                (hf.data().iter().copied().fold(f32::NEG_INFINITY, f32::max) - floor) / s
            }
        };
        let height = top.max(ground_top) + 4.0 + ground.headroom_m / s;
        let bedrock = match &ground.surface {
            GroundSurface::Flat { height_m } => Bedrock::Flat {
                height: (height_m - floor) / s,
            },
            GroundSurface::Heightfield(hf) => Bedrock::from_heightfield(hf, origin_m, s, 0.0),
        };
        let config = SimConfig {
            body_capacity: granules.len(),
            particle_capacity: granules.len() * GRANULE_PARTICLES,
            particle_scale_m: s,
            origin_m,
            gravity_m_s2: Vec3::new(0.0, -super::material::STANDARD_GRAVITY, 0.0),
            bounds_min: Vec3::new(0.0, -1.0, 0.0),
            bounds_max: Vec3::new(ext.x, height * 1.1, ext.z),
            bedrock,
            walls: ground.walls.then_some(Walls {
                min: [0.0, 0.0],
                max: [ext.x, ext.z],
            }),
            material,
        };
        let mut sim = GranularSim::new(config)?;
        for (p, q) in granules {
            sim.add_granule(p, q, Vec3::ZERO, false)?;
        }
        Ok(Self {
            sim,
            events: Vec::new(),
            was_at_rest: false,
        })
    }

    /// Advances one 20 ms frame; records rest, wake and fault events. A fault is returned as the
    /// error and recorded; later calls keep returning it.
    pub fn step_frame(&mut self) -> Result<FrameStats, GranularError> {
        let woke = self.was_at_rest && !self.sim.at_rest();
        if woke {
            self.push_event("wake", String::new());
        }
        match self.sim.step_frame() {
            Ok(st) => {
                if st.came_to_rest {
                    self.push_event("rest", String::new());
                }
                self.was_at_rest = st.at_rest;
                Ok(st)
            }
            Err(e) => {
                if !matches!(e, GranularError::Faulted(_)) {
                    self.push_event("fault", e.to_string());
                }
                Err(e)
            }
        }
    }

    fn push_event(&mut self, kind: &str, detail: String) {
        self.events.push(LabEvent {
            time_s: self.sim.sim_time_s(),
            frame: self.sim.frame(),
            patch: 0,
            kind: kind.into(),
            detail,
        });
    }

    /// Wakes the patch (an external contact); the next frame records a `wake` event.
    pub fn wake(&mut self) {
        self.sim.wake();
    }

    /// Events so far.
    pub fn events(&self) -> &[LabEvent] {
        &self.events
    }
    /// Takes the events recorded since the last call.
    pub fn take_events(&mut self) -> Vec<LabEvent> {
        std::mem::take(&mut self.events)
    }

    /// The simulation.
    pub fn sim(&self) -> &GranularSim {
        &self.sim
    }
    /// The simulation, mutable (to add objects or set velocities).
    pub fn sim_mut(&mut self) -> &mut GranularSim {
        &mut self.sim
    }

    /// Particle positions in world metres.
    pub fn world_positions(&self) -> Vec<Vec3> {
        self.sim
            .state()
            .particles
            .position
            .iter()
            .map(|p| self.sim.to_world(p.truncate()))
            .collect()
    }

    /// Writes the particles as an ASCII PLY: `x y z` in world metres and the body id.
    pub fn write_ply(&self, path: &std::path::Path) -> Result<(), GranularError> {
        let io = |e: std::io::Error| GranularError::Io {
            path: path.display().to_string(),
            message: e.to_string(),
        };
        let f = std::fs::File::create(path).map_err(io)?;
        let mut w = std::io::BufWriter::new(f);
        let p = &self.sim.state().particles;
        write!(
            w,
            "ply\nformat ascii 1.0\ncomment granterra particles, world metres, diameter {} m\nelement vertex {}\nproperty float x\nproperty float y\nproperty float z\nproperty uint body\nend_header\n",
            self.sim.config().particle_scale_m,
            p.len()
        )
        .map_err(io)?;
        for (i, x) in self.world_positions().iter().enumerate() {
            writeln!(w, "{} {} {} {}", x.x, x.y, x.z, p.body[i]).map_err(io)?;
        }
        w.flush().map_err(io)
    }
}
