//! Struct-of-arrays storage of bodies and particles, with capacity fixed at creation.
//!
//! Bodies own a contiguous range of particles (`first_particle .. first_particle + count`).
//! All quantities are in sim units (particle diameter 1, particle mass 1, seconds).

use glam::{Mat3, Quat, Vec3, Vec4};
use serde::Serialize;

use super::GranularError;

/// Particles of one granule.
pub const GRANULE_PARTICLES: usize = 4;
/// Contact-history slots per particle (spring shear model): one per contact, holding its
/// shear displacement and its rolling angle together.
///
/// Twelve hold every contact a granule's particle can have. Spheres of diameter 1 that
/// overlap by less than 4.4% of a diameter fit at most twelve around one (the kissing number;
/// a thirteenth needs the neighbours' centres 1.046 diameters out). Three of the twelve
/// places belong to the particle's own granule, which it never collides with, so at most nine
/// particles of other bodies touch it. The bedrock and at most two walls make twelve. Deeper
/// overlaps (a force of about 70 particle weights at the sand's stiffness) could fit more. A
/// contact beyond the slots still acts, without stored displacement or angle, and is counted
/// ([`super::kernels::ContactCounts::history_overflow`], `history_overflow` in metrics.csv).
pub const HISTORY_SLOTS: usize = 12;
/// Marks an empty history slot.
pub const NO_PARTNER: u32 = u32::MAX;
/// History partner id of the bedrock surface.
pub const PARTNER_BEDROCK: u32 = u32::MAX - 1;
/// History partner id of wall `k` (0..4: -x, +x, -z, +z) is `PARTNER_WALL0 - k`.
pub const PARTNER_WALL0: u32 = u32::MAX - 2;
/// History partner id of a laboratory container's wall.
pub const PARTNER_CONTAINER: u32 = PARTNER_WALL0 - 4;
/// Whether a history partner id is a boundary (the bedrock or a wall), not a particle.
pub fn is_boundary_partner(partner: u32) -> bool {
    (PARTNER_CONTAINER..=PARTNER_BEDROCK).contains(&partner)
}

/// Largest number of bodies (body ids travel as exact `f32` in the kernels).
pub const MAX_BODIES: usize = 1 << 24;

/// Kind of a rigid body.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum BodyKind {
    /// A rigid tetrahedron of four touching particles.
    Granule,
    /// An object: one rigid body of many particles, mass and inertia given from outside.
    Object,
}

/// Body-frame offsets of the four particles of a granule: a regular tetrahedron of edge 1
/// (touching spheres of diameter 1), centred on its centroid.
pub fn granule_offsets() -> [Vec3; GRANULE_PARTICLES] {
    let a = 0.5_f32;
    // Alternate corners of a cube of half-size s: edge 2 sqrt(2) s = 1.
    let s = a / std::f32::consts::SQRT_2;
    [
        Vec3::new(s, s, s),
        Vec3::new(s, -s, -s),
        Vec3::new(-s, s, -s),
        Vec3::new(-s, -s, s),
    ]
}

/// Mass of a granule (four particles of mass 1).
pub const GRANULE_MASS: f32 = GRANULE_PARTICLES as f32;

/// Inertia of a granule about its centroid, isotropic: the four point masses at distance
/// `sqrt(3/8)` give `(2/3) 4 (3/8) = 1`, plus each sphere's own `(2/5) m r^2 = 0.1`.
pub const GRANULE_INERTIA: f32 = 1.4;

/// The rigid bodies, struct of arrays.
#[derive(Debug, Clone, Default)]
pub struct Bodies {
    /// Centre of mass, sim units.
    pub position: Vec<Vec3>,
    /// Orientation (unit quaternion), body to world.
    pub orientation: Vec<Quat>,
    /// Linear momentum.
    pub momentum: Vec<Vec3>,
    /// Angular momentum about the centre of mass, world frame.
    pub angular_momentum: Vec<Vec3>,
    /// Linear velocity (derived from the momentum).
    pub velocity: Vec<Vec3>,
    /// Angular velocity, world frame (derived).
    pub omega: Vec<Vec3>,
    /// Mass.
    pub mass: Vec<f32>,
    /// Inverse mass (0 for frozen bodies).
    pub inv_mass: Vec<f32>,
    /// Inertia tensor in the body frame.
    pub inertia: Vec<Mat3>,
    /// Inverse inertia tensor in the body frame (zero for frozen bodies).
    pub inv_inertia: Vec<Mat3>,
    /// Frozen bodies collide but never move.
    pub frozen: Vec<bool>,
    /// Granule or object.
    pub kind: Vec<BodyKind>,
    /// First particle of the body.
    pub first_particle: Vec<u32>,
    /// Number of particles of the body.
    pub particle_count: Vec<u32>,
    /// Seconds the body has been resting (see [`super::kernels::rest_detect`]).
    pub rest_time: Vec<f32>,
    capacity: usize,
}

/// The particles, struct of arrays.
#[derive(Debug, Clone, Default)]
pub struct Particles {
    /// Owning body.
    pub body: Vec<u32>,
    /// Offset from the body's centre of mass, body frame.
    pub offset: Vec<Vec3>,
    /// World (sim-space) position; `w` holds the body id as an exact `f32`.
    pub position: Vec<Vec4>,
    /// Velocity of the particle centre; `w` is 0.
    pub velocity: Vec<Vec4>,
    /// Contact force of the last substep; `w` is the number of contacts.
    pub force: Vec<Vec4>,
    /// Contact torque about the particle centre of the last substep; `w` is 0.
    pub torque: Vec<Vec4>,
    /// Contact history, [`HISTORY_SLOTS`] slots per particle (the DEM's).
    pub history: ContactHistory,
    /// Contact history of the position-based model: every contact of every particle.
    pub contacts: ContactList,
    capacity: usize,
}

/// Particles per chunk of a [`ContactList`] (the stages' chunk, so a chunk of particles and
/// its contacts go to one work item).
pub const CONTACT_CHUNK: usize = super::kernels::PARTICLE_CHUNK;

/// The contacts of one chunk of [`CONTACT_CHUNK`] particles: particle `k` of the chunk has the
/// entries `start[k]..start[k + 1]`, in the order its contact stage wrote them.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct ContactChunk {
    /// Where each particle's entries begin (one more entry than particles).
    pub start: Vec<u32>,
    /// Each entry's partner: a particle index or a boundary id (`PARTNER_*`).
    pub partner: Vec<u32>,
    /// Each entry's carried tangential displacement.
    pub shear: Vec<Vec3>,
}

impl ContactChunk {
    /// The entries of the chunk's `k`-th particle.
    #[inline(always)]
    pub fn of(&self, k: usize) -> std::ops::Range<usize> {
        self.start[k] as usize..self.start[k + 1] as usize
    }

    /// Empties the chunk for rewriting: call [`Self::begin`] for each particle in order, push
    /// its entries, then [`Self::finish`].
    pub fn clear(&mut self) {
        self.start.clear();
        self.partner.clear();
        self.shear.clear();
    }

    /// Starts the next particle's entries.
    #[inline(always)]
    pub fn begin(&mut self) {
        self.start.push(self.partner.len() as u32);
    }

    /// Adds an entry to the current particle.
    #[inline(always)]
    pub fn push(&mut self, partner: u32, shear: Vec3) {
        self.partner.push(partner);
        self.shear.push(shear);
    }

    /// Ends the chunk after its last particle.
    pub fn finish(&mut self) {
        self.start.push(self.partner.len() as u32);
    }

    fn particles(&self) -> usize {
        self.start.len().saturating_sub(1)
    }

    fn bytes(&self) -> usize {
        4 * (self.start.capacity() + self.partner.capacity()) + 12 * self.shear.capacity()
    }
}

/// Contact history that holds every contact, however many a particle has: a list of entries
/// (partner and carried displacement) per particle, stored by chunks of [`CONTACT_CHUNK`]
/// particles so that the stage that rewrites them runs one chunk per work item. Chunk `c`
/// holds particles `c * CONTACT_CHUNK ..`; every chunk but the last is full.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct ContactList {
    /// The chunks, in particle order.
    pub chunks: Vec<ContactChunk>,
}

impl ContactList {
    /// Appends a particle without contacts.
    pub fn push_particle(&mut self) {
        if self
            .chunks
            .last()
            .is_none_or(|c| c.particles() == CONTACT_CHUNK)
        {
            self.chunks.push(ContactChunk {
                start: vec![0],
                ..ContactChunk::default()
            });
        }
        let c = self.chunks.last_mut().expect("a chunk was just ensured");
        c.start.push(c.partner.len() as u32);
    }

    /// Number of particles.
    pub fn len(&self) -> usize {
        self.chunks.iter().map(ContactChunk::particles).sum()
    }

    /// Whether it holds no particle.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// The entries of particle `i`: the chunk and the range within it.
    #[inline(always)]
    pub fn of(&self, i: usize) -> (&ContactChunk, std::ops::Range<usize>) {
        let c = &self.chunks[i / CONTACT_CHUNK];
        (c, c.of(i % CONTACT_CHUNK))
    }

    /// Entries over all particles.
    pub fn entries(&self) -> usize {
        self.chunks.iter().map(|c| c.partner.len()).sum()
    }

    /// Bytes allocated now.
    pub fn bytes(&self) -> usize {
        self.chunks.iter().map(ContactChunk::bytes).sum()
    }

    /// Gives every particle `i` with `take[i]` its entries in `from` (a list of the same
    /// particles), the others keeping theirs, in order.
    pub fn restore(&mut self, from: &ContactList, take: &[bool]) {
        debug_assert_eq!(self.len(), from.len());
        let mut spare = ContactChunk::default();
        for (c, (cur, old)) in self.chunks.iter_mut().zip(&from.chunks).enumerate() {
            let base = c * CONTACT_CHUNK;
            let n = cur.particles();
            if !take[base..base + n].iter().any(|&t| t) {
                continue;
            }
            spare.clear();
            for k in 0..n {
                let src = if take[base + k] { &*old } else { &*cur };
                spare.begin();
                let r = src.of(k);
                spare.partner.extend_from_slice(&src.partner[r.clone()]);
                spare.shear.extend_from_slice(&src.shear[r]);
            }
            spare.finish();
            std::mem::swap(cur, &mut spare);
        }
    }

    /// Removes particles `lo..hi`: their entries go, entries whose partner was removed are
    /// dropped and the other particle ids move down ([`renumber_partner`]), each particle's
    /// remaining entries kept in order; the chunks are cut again at [`CONTACT_CHUNK`].
    pub fn remove_particles(&mut self, lo: usize, hi: usize) {
        let old = std::mem::take(&mut self.chunks);
        let mut i = 0usize;
        for c in &old {
            for k in 0..c.particles() {
                if !(lo..hi).contains(&i) {
                    self.push_particle();
                    let out = self.chunks.last_mut().expect("pushed");
                    for e in c.of(k) {
                        if let Some(q) = renumber_partner(c.partner[e], lo as u32, hi as u32) {
                            out.push(q, c.shear[e]);
                        }
                    }
                    *out.start.last_mut().expect("pushed") = out.partner.len() as u32;
                }
                i += 1;
            }
        }
    }
}

/// Contact history of the spring shear model, [`HISTORY_SLOTS`] slots per particle, one per
/// contact, filled from the front (the first `NO_PARTNER` ends a particle's list).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct ContactHistory {
    /// Partner of each slot: a particle index, a boundary id (`PARTNER_*`), or `NO_PARTNER`.
    pub partner: Vec<u32>,
    /// Tangential (shear) displacement of each slot, in the contact's tangent plane.
    pub shear: Vec<Vec3>,
    /// Rolling angle of each slot (rolling resistance), in the contact's tangent plane.
    pub roll: Vec<Vec3>,
}

/// The history slots of one particle, or of a run of particles, as the contact stage
/// rewrites them.
#[derive(Debug)]
pub struct HistoryMut<'a> {
    /// Partners, [`HISTORY_SLOTS`] entries a particle.
    pub partner: &'a mut [u32],
    /// Shear displacements.
    pub shear: &'a mut [Vec3],
    /// Rolling angles.
    pub roll: &'a mut [Vec3],
}

impl HistoryMut<'_> {
    /// The slots of the `k`-th particle of this run.
    pub fn particle(&mut self, k: usize) -> HistoryMut<'_> {
        let r = k * HISTORY_SLOTS..(k + 1) * HISTORY_SLOTS;
        HistoryMut {
            partner: &mut self.partner[r.clone()],
            shear: &mut self.shear[r.clone()],
            roll: &mut self.roll[r],
        }
    }
}

impl ContactHistory {
    /// Empty history for up to `capacity` particles.
    pub fn with_capacity(capacity: usize) -> Self {
        Self {
            partner: Vec::with_capacity(capacity * HISTORY_SLOTS),
            shear: Vec::with_capacity(capacity * HISTORY_SLOTS),
            roll: Vec::with_capacity(capacity * HISTORY_SLOTS),
        }
    }

    /// Bytes per particle.
    pub const BYTES_PER_PARTICLE: usize = HISTORY_SLOTS * (4 + 12 + 12);

    /// Appends the empty slots of one particle.
    pub fn push_particle(&mut self) {
        self.partner
            .extend(std::iter::repeat_n(NO_PARTNER, HISTORY_SLOTS));
        self.shear
            .extend(std::iter::repeat_n(Vec3::ZERO, HISTORY_SLOTS));
        self.roll
            .extend(std::iter::repeat_n(Vec3::ZERO, HISTORY_SLOTS));
    }

    /// Removes the slots of particles `first .. first + count`.
    pub fn drain_particles(&mut self, first: usize, count: usize) {
        let r = first * HISTORY_SLOTS..(first + count) * HISTORY_SLOTS;
        self.partner.drain(r.clone());
        self.shear.drain(r.clone());
        self.roll.drain(r);
    }

    /// The slots in parallel chunks of `particles` particles each, with the chunk's index.
    pub fn par_chunks_mut(
        &mut self,
        particles: usize,
    ) -> impl rayon::iter::IndexedParallelIterator<Item = HistoryMut<'_>> {
        use rayon::prelude::*;
        let n = particles * HISTORY_SLOTS;
        self.partner
            .par_chunks_mut(n)
            .zip(self.shear.par_chunks_mut(n))
            .zip(self.roll.par_chunks_mut(n))
            .map(|((partner, shear), roll)| HistoryMut {
                partner,
                shear,
                roll,
            })
    }

    /// Renumbers every particle's partners after particles `lo..hi` were removed
    /// ([`renumber_partner`]): slots of removed partners are dropped, the rest kept in order.
    pub fn renumber(&mut self, lo: u32, hi: u32) {
        let chunks = self
            .partner
            .chunks_exact_mut(HISTORY_SLOTS)
            .zip(self.shear.chunks_exact_mut(HISTORY_SLOTS))
            .zip(self.roll.chunks_exact_mut(HISTORY_SLOTS));
        for ((slots, shear), roll) in chunks {
            let mut kept = 0;
            for s in 0..HISTORY_SLOTS {
                let q = slots[s];
                if q == NO_PARTNER {
                    break;
                }
                let Some(key) = renumber_partner(q, lo, hi) else {
                    continue;
                };
                slots[kept] = key;
                shear[kept] = shear[s];
                roll[kept] = roll[s];
                kept += 1;
            }
            for s in kept..HISTORY_SLOTS {
                if slots[s] == NO_PARTNER {
                    break;
                }
                slots[s] = NO_PARTNER;
                shear[s] = Vec3::ZERO;
                roll[s] = Vec3::ZERO;
            }
        }
    }
}

impl Bodies {
    /// Empty storage for up to `capacity` bodies.
    pub fn with_capacity(capacity: usize) -> Self {
        Self {
            position: Vec::with_capacity(capacity),
            orientation: Vec::with_capacity(capacity),
            momentum: Vec::with_capacity(capacity),
            angular_momentum: Vec::with_capacity(capacity),
            velocity: Vec::with_capacity(capacity),
            omega: Vec::with_capacity(capacity),
            mass: Vec::with_capacity(capacity),
            inv_mass: Vec::with_capacity(capacity),
            inertia: Vec::with_capacity(capacity),
            inv_inertia: Vec::with_capacity(capacity),
            frozen: Vec::with_capacity(capacity),
            kind: Vec::with_capacity(capacity),
            first_particle: Vec::with_capacity(capacity),
            particle_count: Vec::with_capacity(capacity),
            rest_time: Vec::with_capacity(capacity),
            capacity,
        }
    }
    /// Number of bodies.
    pub fn len(&self) -> usize {
        self.position.len()
    }
    /// Whether there are no bodies.
    pub fn is_empty(&self) -> bool {
        self.position.is_empty()
    }
    /// Capacity fixed at creation.
    pub fn capacity(&self) -> usize {
        self.capacity
    }
    /// Bytes of one body's buffers.
    pub const BYTES_PER_BODY: usize = 12 * 6 + 16 + 8 + 36 * 2 + 1 + 1 + 8 + 4;

    /// Bytes of all body buffers at capacity.
    pub fn bytes(&self) -> usize {
        self.capacity * Self::BYTES_PER_BODY
    }
}

impl Particles {
    /// The particles' positions (sim units) as `[x, y, z]`, in order.
    pub fn xyz(&self) -> impl Iterator<Item = [f32; 3]> + '_ {
        self.position.iter().map(|p| p.truncate().to_array())
    }

    /// Empty storage for up to `capacity` particles.
    pub fn with_capacity(capacity: usize) -> Self {
        Self {
            body: Vec::with_capacity(capacity),
            offset: Vec::with_capacity(capacity),
            position: Vec::with_capacity(capacity),
            velocity: Vec::with_capacity(capacity),
            force: Vec::with_capacity(capacity),
            torque: Vec::with_capacity(capacity),
            history: ContactHistory::with_capacity(capacity),
            contacts: ContactList::default(),
            capacity,
        }
    }
    /// Number of particles.
    pub fn len(&self) -> usize {
        self.body.len()
    }
    /// Whether there are no particles.
    pub fn is_empty(&self) -> bool {
        self.body.is_empty()
    }
    /// Capacity fixed at creation.
    pub fn capacity(&self) -> usize {
        self.capacity
    }
    /// Bytes of one particle's buffers, its contact history included.
    pub const BYTES_PER_PARTICLE: usize = 4 + 12 + 16 * 4 + ContactHistory::BYTES_PER_PARTICLE;

    /// Bytes of all particle buffers at capacity.
    pub fn bytes(&self) -> usize {
        self.capacity * Self::BYTES_PER_PARTICLE
    }
}

/// Bodies and particles together.
#[derive(Debug, Clone, Default)]
pub struct State {
    /// The rigid bodies.
    pub bodies: Bodies,
    /// Their particles.
    pub particles: Particles,
}

/// A contact-history partner key once particles `lo..hi` were removed: `None` for a removed
/// partner, particle ids above them moved down by `hi - lo`, boundary ids kept. Shared by the
/// CPU stepper's and the GPU backend's body removal.
pub fn renumber_partner(q: u32, lo: u32, hi: u32) -> Option<u32> {
    if q >= (1 << 24) {
        return Some(q);
    }
    if (lo..hi).contains(&q) {
        return None;
    }
    Some(if q >= hi { q - (hi - lo) } else { q })
}

impl State {
    /// Empty state with fixed capacities.
    pub fn with_capacity(bodies: usize, particles: usize) -> Result<Self, GranularError> {
        if bodies > MAX_BODIES {
            return Err(GranularError::CapacityExceeded {
                what: "bodies",
                capacity: MAX_BODIES,
                requested: bodies,
            });
        }
        Ok(Self {
            bodies: Bodies::with_capacity(bodies),
            particles: Particles::with_capacity(particles),
        })
    }

    /// Adds a rigid body with the given particle offsets (body frame), mass and body-frame
    /// inertia; refuses beyond capacity or with a non-finite or non-positive mass/inertia.
    pub fn add_body(
        &mut self,
        kind: BodyKind,
        offsets: &[Vec3],
        mass: f32,
        inertia: Mat3,
        position: Vec3,
        orientation: Quat,
        velocity: Vec3,
        omega: Vec3,
        frozen: bool,
    ) -> Result<u32, GranularError> {
        let b = &mut self.bodies;
        let p = &mut self.particles;
        if b.len() + 1 > b.capacity {
            return Err(GranularError::CapacityExceeded {
                what: "bodies",
                capacity: b.capacity,
                requested: b.len() + 1,
            });
        }
        if p.len() + offsets.len() > p.capacity {
            return Err(GranularError::CapacityExceeded {
                what: "particles",
                capacity: p.capacity,
                requested: p.len() + offsets.len(),
            });
        }
        if offsets.is_empty() {
            return Err(GranularError::InvalidParameter {
                field: "body.offsets".into(),
                value: 0.0,
                reason: "a body needs at least one particle",
            });
        }
        if !(mass.is_finite() && mass > 0.0) {
            return Err(GranularError::InvalidParameter {
                field: "body.mass".into(),
                value: mass,
                reason: "must be positive and finite",
            });
        }
        let det = inertia.determinant();
        if !(det.is_finite() && det > 0.0 && inertia.is_finite()) {
            return Err(GranularError::InvalidParameter {
                field: "body.inertia".into(),
                value: det,
                reason: "must be finite and positive definite",
            });
        }
        let finite3 = |v: Vec3| v.is_finite();
        for (name, v) in [
            ("body.position", position),
            ("body.velocity", velocity),
            ("body.angular_velocity", omega),
        ] {
            if !finite3(v) {
                return Err(GranularError::InvalidParameter {
                    field: name.into(),
                    value: f32::NAN,
                    reason: "must be finite",
                });
            }
        }
        if let Some(o) = offsets.iter().find(|o| !o.is_finite()) {
            return Err(GranularError::InvalidParameter {
                field: "body.offsets".into(),
                value: o.x + o.y + o.z,
                reason: "must be finite",
            });
        }
        if !orientation.is_finite() || orientation.length_squared() < 1e-12 {
            return Err(GranularError::InvalidParameter {
                field: "body.orientation".into(),
                value: orientation.length(),
                reason: "must be a finite non-zero quaternion",
            });
        }
        let q = orientation.normalize();
        let id = b.len() as u32;
        let (velocity, omega) = if frozen {
            (Vec3::ZERO, Vec3::ZERO)
        } else {
            (velocity, omega)
        };
        let rot = Mat3::from_quat(q);
        let inertia_world = rot * inertia * rot.transpose();
        b.position.push(position);
        b.orientation.push(q);
        b.momentum.push(velocity * mass);
        b.angular_momentum.push(inertia_world * omega);
        b.velocity.push(velocity);
        b.omega.push(omega);
        b.mass.push(mass);
        b.inv_mass.push(if frozen { 0.0 } else { 1.0 / mass });
        b.inertia.push(inertia);
        b.inv_inertia.push(if frozen {
            Mat3::ZERO
        } else {
            inertia.inverse()
        });
        b.frozen.push(frozen);
        b.kind.push(kind);
        b.first_particle.push(p.len() as u32);
        b.particle_count.push(offsets.len() as u32);
        b.rest_time.push(0.0);
        for &o in offsets {
            let r = q * o;
            let x = position + r;
            let v = velocity + omega.cross(r);
            p.body.push(id);
            p.offset.push(o);
            p.position.push(x.extend(id as f32));
            p.velocity.push(v.extend(0.0));
            p.force.push(Vec4::ZERO);
            p.torque.push(Vec4::ZERO);
            p.history.push_particle();
            p.contacts.push_particle();
        }
        Ok(id)
    }

    /// Removes body `body` and its particles; the bodies after it move down one id and their
    /// particles down by the removed count (ids in `position.w` and in the other particles'
    /// contact histories follow; slots whose partner was removed are dropped, each particle's
    /// remaining slots kept in order and compact). Returns the removed body's first particle
    /// and particle count. Nothing else changes: no other body's momentum, pose or history
    /// value.
    pub fn remove_body(&mut self, body: u32) -> Result<(usize, usize), GranularError> {
        let b = &mut self.bodies;
        let k = body as usize;
        if k >= b.len() {
            return Err(GranularError::NoSuchBody(body));
        }
        let first = b.first_particle[k] as usize;
        let count = b.particle_count[k] as usize;
        b.position.remove(k);
        b.orientation.remove(k);
        b.momentum.remove(k);
        b.angular_momentum.remove(k);
        b.velocity.remove(k);
        b.omega.remove(k);
        b.mass.remove(k);
        b.inv_mass.remove(k);
        b.inertia.remove(k);
        b.inv_inertia.remove(k);
        b.frozen.remove(k);
        b.kind.remove(k);
        b.first_particle.remove(k);
        b.particle_count.remove(k);
        b.rest_time.remove(k);
        for f in &mut b.first_particle[k..] {
            *f -= count as u32;
        }
        let p = &mut self.particles;
        let gone = first..first + count;
        p.body.drain(gone.clone());
        p.offset.drain(gone.clone());
        p.position.drain(gone.clone());
        p.velocity.drain(gone.clone());
        p.force.drain(gone.clone());
        p.torque.drain(gone.clone());
        p.history.drain_particles(first, count);
        for (id, x) in p.body.iter_mut().zip(&mut p.position) {
            if *id > body {
                *id -= 1;
                x.w = *id as f32;
            }
        }
        // Contact histories: partners are particle ids (or boundary ids, kept).
        p.history.renumber(first as u32, (first + count) as u32);
        p.contacts.remove_particles(first, first + count);
        Ok((first, count))
    }

    /// Adds a granule (four touching particles) at `position` with `orientation`.
    pub fn add_granule(
        &mut self,
        position: Vec3,
        orientation: Quat,
        velocity: Vec3,
        omega: Vec3,
        frozen: bool,
    ) -> Result<u32, GranularError> {
        self.add_body(
            BodyKind::Granule,
            &granule_offsets(),
            GRANULE_MASS,
            Mat3::from_diagonal(Vec3::splat(GRANULE_INERTIA)),
            position,
            orientation,
            velocity,
            omega,
            frozen,
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A list of `n` particles where particle `i` has partners `partners(i)`, with the shear
    /// `(i, partner, 0)`.
    fn list(n: usize, partners: impl Fn(usize) -> Vec<u32>) -> ContactList {
        let mut l = ContactList::default();
        for i in 0..n {
            l.push_particle();
            let c = l.chunks.last_mut().unwrap();
            for q in partners(i) {
                c.push(q, Vec3::new(i as f32, q as f32, 0.0));
            }
            *c.start.last_mut().unwrap() = c.partner.len() as u32;
        }
        l
    }

    #[test]
    fn a_contact_list_keeps_its_chunks_full_and_renumbers_on_removal() {
        let n = 2 * CONTACT_CHUNK + 17;
        // Each particle touches its two neighbours and, for every third one, the bedrock.
        let partners = |i: usize| {
            let mut v = vec![(i + n - 1) as u32 % n as u32, (i + 1) as u32 % n as u32];
            if i % 3 == 0 {
                v.push(PARTNER_BEDROCK);
            }
            v
        };
        let mut l = list(n, partners);
        assert_eq!(l.len(), n);
        assert_eq!(l.chunks.len(), 3);
        let (c, r) = l.of(CONTACT_CHUNK + 4);
        assert_eq!(
            &c.partner[r],
            &[CONTACT_CHUNK as u32 + 3, CONTACT_CHUNK as u32 + 5]
        );
        // Remove particles 10..20: the particles after them move down by ten.
        l.remove_particles(10, 20);
        assert_eq!(l.len(), n - 10);
        assert_eq!(l.chunks.len(), 3);
        assert!(
            l.chunks[..2]
                .iter()
                .all(|c| c.start.len() == CONTACT_CHUNK + 1)
        );
        // Old particle 9 lost its partner 10, kept 8.
        let (c, r) = l.of(9);
        assert_eq!(&c.partner[r.clone()], &[8, PARTNER_BEDROCK]);
        assert_eq!(c.shear[r.start], Vec3::new(9.0, 8.0, 0.0));
        // Old particle 20 (now 10) lost 19, kept 21 (now 11).
        let (c, r) = l.of(10);
        assert_eq!(&c.partner[r.clone()], &[11]);
        assert_eq!(c.shear[r.start], Vec3::new(20.0, 21.0, 0.0));
        // Old particle 30 (now 20): partners 29, 31 and the bedrock, renumbered.
        let (c, r) = l.of(20);
        assert_eq!(&c.partner[r], &[19, 21, PARTNER_BEDROCK]);
        assert_eq!(
            l.entries(),
            (0..n)
                .filter(|i| !(10..20).contains(i))
                .map(|i| {
                    partners(i)
                        .iter()
                        .filter(|&&q| !(10..20).contains(&q))
                        .count()
                })
                .sum::<usize>()
        );
    }
}
