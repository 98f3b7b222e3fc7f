//! The position-based granular model: the same rigid tetrahedral granules and objects as the
//! DEM, stepped in a few substeps of a few contact iterations per 20 ms frame.
//!
//! After Macklin, Mueller, Chentanez & Kim 2014 ("Unified particle physics for real-time
//! applications"): every contact between particles of different bodies is a position
//! constraint `|x_i - x_j| >= d` with static and kinetic friction on the tangential
//! displacement of its contact points, solved by Jacobi iterations. Each contact's correction
//! is an impulse split by the two bodies' generalized inverse masses along it at the contact
//! point; each body takes its contacts' impulses averaged over its effective contact count
//! ([`body_sum`]); mass scaling (the upper granule of a pair lighter by `exp(k dh)` in the
//! solve) lets a deep bed stand in a few iterations. Each contact carries its tangential
//! displacement across substeps in the contact history, so static friction holds a contact
//! at its anchor. After the iterations the velocities are the displacement over the substep;
//! one velocity pass then gives each approaching contact its restitution, removes the
//! separating velocity that resolving an overlap leaves and applies dynamic friction (Mueller
//! et al. 2020, "Detailed rigid body simulation with extended position based dynamics", with
//! their threshold of `2 |g| dt` under which a contact takes no restitution).
//!
//! A substep is these stages, each a plain-slice function over bodies or particles, chunked
//! for rayon and gather-style (every particle sums its own contacts in its pairs' order), so
//! a run is bit-identical across runs and thread counts: [`pbd_predict`], [`pbd_positions`],
//! the neighbour lists' update, [`PbdScratch::load`] (the pairs near enough to touch in the
//! substep), `iterations` times [`pbd_contacts`] + [`pbd_apply`] + [`pbd_positions`], then
//! [`pbd_velocities`] with the particles' velocities, [`pbd_pre_velocities`],
//! [`pbd_velocity_pass`] (which also writes the contact history) and [`pbd_apply_velocity`].
//! A frame takes [`substeps_for`] substeps: [`PbdMaterial::min_substeps`] unless its fastest
//! particle would travel more than [`PbdMaterial::max_travel`] in one.

use glam::{Mat3, Quat, Vec3, Vec4};
use rayon::prelude::*;

use super::boundary::{Bedrock, Container, Walls};
use super::kernels::PARTICLE_CHUNK;
use super::material::{Material, PbdMaterial};
use super::neighbors::NeighbourList;
use super::state::{
    Bodies, BodyKind, ContactList, PARTNER_BEDROCK, PARTNER_CONTAINER, PARTNER_WALL0, State,
    is_boundary_partner,
};
use super::{FRAME_DT, PARTICLE_RADIUS};

/// Bodies per parallel work item of the body stages.
const BODY_CHUNK: usize = 1024;

/// The friction and restitution of one substep in sim units.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PbdParams {
    /// Substep, seconds.
    pub dt: f32,
    /// Friction of granule contacts (static and kinetic alike).
    pub mu: f32,
    /// Friction of bedrock contacts.
    pub mu_bed: f32,
    /// Friction of wall contacts.
    pub mu_wall: f32,
    /// Restitution.
    pub restitution: f32,
    /// Normal speed under which a contact takes no restitution (`2 |g| dt`), sim units per
    /// second.
    pub restitution_threshold: f32,
    /// Over-relaxation of the averaged corrections.
    pub relaxation: f32,
    /// Mass scaling of granule pairs per diameter of height.
    pub mass_scaling: f32,
    /// Unit vector against gravity (the height of mass scaling).
    pub up: Vec3,
}

impl PbdParams {
    /// The parameters of a substep of `dt` seconds for `material` under `gravity` (sim units).
    pub fn new(material: &Material, gravity: Vec3, dt: f32) -> Self {
        Self {
            dt,
            mu: material.friction,
            mu_bed: material.bedrock_friction,
            mu_wall: material.wall_friction,
            restitution: material.pbd.restitution,
            restitution_threshold: 2.0 * gravity.length() * dt,
            relaxation: material.pbd.relaxation,
            mass_scaling: material.pbd.mass_scaling,
            up: if gravity == Vec3::ZERO {
                Vec3::Y
            } else {
                -gravity.normalize()
            },
        }
    }
}

/// What a substep's boundaries are.
#[derive(Debug, Clone, Copy)]
pub struct PbdBoundaries<'a> {
    /// The bedrock.
    pub bedrock: &'a Bedrock,
    /// The walls, if any.
    pub walls: Option<&'a Walls>,
    /// A laboratory container, if any.
    pub container: Option<&'a Container>,
}

/// Per-substep scratch of the position-based stepper (no allocation after the first substep
/// at a size).
#[derive(Debug, Clone, Default)]
pub struct PbdScratch {
    /// Particle positions at the start of the substep.
    pub start: Vec<Vec3>,
    /// Particle velocities before the position solve (for the restitution).
    pub pre_velocity: Vec<Vec4>,
    /// Per particle: the summed positional (or velocity) impulse of its contacts on its body
    /// (`xyz`) and the sum of their magnitudes (`w`).
    pub correction: Vec<Vec4>,
    /// Per particle: the summed moment of those impulses about its body's centre (`xyz`) and
    /// the largest magnitude (`w`).
    pub angular: Vec<Vec4>,
    /// Body positions at the start of the substep.
    pub body_start: Vec<Vec3>,
    /// Body orientations at the start of the substep.
    pub body_start_orientation: Vec<Quat>,
    /// Body velocities after gravity, before the position solve.
    pub body_pre_velocity: Vec<Vec3>,
    /// Body angular velocities before the position solve.
    pub body_pre_omega: Vec<Vec3>,
    /// Rotation vector of each body over the substep so far.
    pub body_rotation: Vec<Vec3>,
    /// World-frame inverse inertia of each body for the substep.
    pub body_inv_inertia: Vec<Mat3>,
    /// Each body's inverse inertia where it is isotropic (a granule: the same in every frame),
    /// -1 where it is not.
    pub body_iso_inertia: Vec<f32>,
    /// Whether each body is a granule (mass scaling applies between granules).
    pub body_granule: Vec<bool>,
    /// Body positions at the start of the frame.
    pub frame_start: Vec<Vec3>,
    /// Body orientations at the start of the frame.
    pub frame_start_orientation: Vec<Quat>,
    /// The contact history at the start of the frame (what a sleeping granule's particles
    /// keep).
    pub frame_start_contacts: ContactList,
    /// Per particle: whether its granule slept at the end of the frame.
    pub asleep: Vec<bool>,
    /// Per body: frames in a row it moved less than the sleeping limit ([`Self::sleep`]).
    pub slow_frames: Vec<u32>,
    /// Per body: its parent in the islands' union-find ([`Self::sleep`]).
    pub island: Vec<u32>,
    /// Per island root: whether one of its bodies is not slow.
    pub island_awake: Vec<bool>,
    /// Rotation vector of each body over the frame so far.
    pub frame_rotation: Vec<Vec3>,
    /// Each body's velocity, angular velocity and angular momentum averaged over the last
    /// frame ([`PbdScratch::end_frame`]): what rest detection sees.
    pub frame_velocity: Vec<Vec3>,
    /// See `frame_velocity`.
    pub frame_omega: Vec<Vec3>,
    /// See `frame_velocity`.
    pub frame_angular_momentum: Vec<Vec3>,
    /// Per chunk of particles: the substep's near pairs ([`NearPairs`]).
    pub pairs: Vec<NearPairs>,
    /// Per particle, for its boundaries (bedrock, the four walls, the container): the overlap
    /// summed over the substep's iterations, as [`NearPairs::lambda`].
    pub boundary_lambda: Vec<[f32; BOUNDARY_SLOTS]>,
    /// The same per particle for its boundaries, as [`NearPairs::shear`].
    pub boundary_shear: Vec<[Vec3; BOUNDARY_SLOTS]>,
    /// Per particle, bit `s` set where boundary slot `s` lies within the substep's margin
    /// after the prediction (the boundaries' near pairs): the iterations test only these.
    pub boundary_near: Vec<u8>,
}

/// Particles per chunk of the particle stages (and of [`NearPairs`]).
const CHUNK: usize = PARTICLE_CHUNK;

/// The least margin (diameters) beyond touching within which a pair is a contact candidate of
/// a substep ([`near_margin`]).
pub const NEAR_MARGIN: f32 = 0.1;

/// How much farther than touching (diameters) a pair may be after the prediction to be a
/// contact candidate of a substep in which the fastest particle travels `travel`: the
/// iterations' corrections move a particle by less than that travel, or by less than
/// [`NEAR_MARGIN`] in a bed at rest; at most the neighbour lists' skin and half.
pub fn near_margin(travel: f32, skin: f32) -> f32 {
    travel.max(NEAR_MARGIN).min(1.5 * skin.max(NEAR_MARGIN))
}

/// The contact candidates of a chunk of particles for one substep: the entries of their
/// neighbour lists closer than `1 + margin` ([`near_margin`]) after the prediction, in list
/// order.
/// Particle `base + k` has the pairs `start[k]..start[k + 1]`.
#[derive(Debug, Clone, Default)]
pub struct NearPairs {
    /// Where each particle's pairs begin (one more entry than particles).
    pub start: Vec<u32>,
    /// The partner particle of each pair.
    pub partner: Vec<u32>,
    /// Each pair's overlap summed over the substep's iterations (the normal correction that
    /// bounds its friction).
    pub lambda: Vec<f32>,
    /// Each pair's tangential displacement carried from earlier substeps (its contact
    /// history), zero for a new pair.
    pub shear: Vec<Vec3>,
}

impl NearPairs {
    /// The pairs of the `k`-th particle of the chunk.
    #[inline(always)]
    fn of(&self, k: usize) -> std::ops::Range<usize> {
        self.start[k] as usize..self.start[k + 1] as usize
    }

    fn bytes(&self) -> usize {
        4 * (self.start.capacity() + self.partner.capacity() + self.lambda.capacity())
            + 12 * self.shear.capacity()
    }
}

/// History partner ids of the boundary slots (bedrock, walls 0-3, container).
const BOUNDARY_PARTNERS: [u32; BOUNDARY_SLOTS] = [
    PARTNER_BEDROCK,
    PARTNER_WALL0,
    PARTNER_WALL0 - 1,
    PARTNER_WALL0 - 2,
    PARTNER_WALL0 - 3,
    PARTNER_CONTAINER,
];

/// Boundary contacts a particle can have: the bedrock, four walls and a container.
pub const BOUNDARY_SLOTS: usize = 6;

impl PbdScratch {
    /// Bytes allocated now.
    pub fn bytes(&self) -> usize {
        16 * (self.pre_velocity.capacity() + self.correction.capacity() + self.angular.capacity())
            + 12 * (self.start.capacity()
                + self.body_start.capacity()
                + self.body_pre_velocity.capacity()
                + self.body_pre_omega.capacity()
                + self.body_rotation.capacity())
            + 16 * self.body_start_orientation.capacity()
            + 36 * self.body_inv_inertia.capacity()
            + 4 * self.body_iso_inertia.capacity()
            + self.body_granule.capacity()
            + 16 * self.frame_start_orientation.capacity()
            + self.frame_start_contacts.bytes()
            + self.asleep.capacity()
            + 4 * (self.slow_frames.capacity() + self.island.capacity())
            + self.island_awake.capacity()
            + 12 * (self.frame_start.capacity()
                + self.frame_rotation.capacity()
                + self.frame_velocity.capacity()
                + self.frame_omega.capacity()
                + self.frame_angular_momentum.capacity())
            + self.pairs.iter().map(NearPairs::bytes).sum::<usize>()
            + 4 * BOUNDARY_SLOTS * self.boundary_lambda.capacity()
            + 12 * BOUNDARY_SLOTS * self.boundary_shear.capacity()
            + self.boundary_near.capacity()
    }

    /// Finds the substep's near pairs (closer than `1 + margin`) among the neighbour lists at
    /// the predicted `positions`, and the boundaries within `margin` of each particle, and
    /// loads each one's carried tangential displacement from the contact history (by partner
    /// id); clears the summed overlaps.
    pub fn load(
        &mut self,
        params: &PbdParams,
        bounds: PbdBoundaries<'_>,
        lists: &NeighbourList,
        positions: &[Vec4],
        margin: f32,
        history: &ContactList,
    ) {
        let particles = positions.len();
        let chunks = particles.div_ceil(CHUNK);
        self.pairs.resize_with(chunks, NearPairs::default);
        self.boundary_lambda.clear();
        self.boundary_lambda
            .resize(particles, [0.0; BOUNDARY_SLOTS]);
        self.boundary_shear
            .resize(particles, [Vec3::ZERO; BOUNDARY_SLOTS]);
        self.boundary_near.resize(particles, 0);
        let reach2 = (1.0 + margin) * (1.0 + margin);
        self.pairs
            .par_iter_mut()
            .zip(self.boundary_shear.par_chunks_mut(CHUNK))
            .zip(self.boundary_near.par_chunks_mut(CHUNK))
            .zip(history.chunks.par_iter())
            .enumerate()
            .for_each(|(c, (((pr, bs), near), h))| {
                pr.start.clear();
                pr.partner.clear();
                pr.lambda.clear();
                pr.shear.clear();
                let base = c * CHUNK;
                for k in 0..bs.len() {
                    let had = h.of(k);
                    let (partners, shears) = (&h.partner[had.clone()], &h.shear[had]);
                    let find = |q: u32| {
                        partners
                            .iter()
                            .position(|&p| p == q)
                            .map_or(Vec3::ZERO, |s| shears[s])
                    };
                    let xi = positions[base + k].truncate();
                    pr.start.push(pr.partner.len() as u32);
                    for &j in lists.neighbours(base + k) {
                        if (xi - positions[j as usize].truncate()).length_squared() < reach2 {
                            pr.partner.push(j);
                            pr.lambda.push(0.0);
                            pr.shear.push(find(j));
                        }
                    }
                    for (b, &q) in BOUNDARY_PARTNERS.iter().enumerate() {
                        bs[k][b] = find(q);
                    }
                    let mut mask = 0u8;
                    for_each_boundary(
                        params,
                        bounds,
                        xi,
                        margin,
                        ALL_BOUNDARIES,
                        |slot, _, pen, _, _| {
                            if pen > -margin {
                                mask |= 1 << slot;
                            }
                        },
                    );
                    near[k] = mask;
                }
                pr.start.push(pr.partner.len() as u32);
            });
    }

    /// Starts a frame: the bodies' poses now, no rotation yet, and the contact history now
    /// where it is given (what sleeping puts back, [`Self::sleep`]).
    pub fn begin_frame(&mut self, bodies: &Bodies, contacts: Option<&ContactList>) {
        match contacts {
            Some(c) => self.frame_start_contacts.clone_from(c),
            None => self.frame_start_contacts.chunks.clear(),
        }
        self.frame_start.clear();
        self.frame_start.extend_from_slice(&bodies.position);
        self.frame_start_orientation.clear();
        self.frame_start_orientation
            .extend_from_slice(&bodies.orientation);
        self.frame_rotation.clear();
        self.frame_rotation.resize(bodies.len(), Vec3::ZERO);
    }

    /// Ends a frame of `frame_dt` seconds: each body's velocity and angular velocity averaged
    /// over it (its displacement and rotation over `frame_dt`) with the angular momentum that
    /// follows, into `frame_velocity`, `frame_omega` and `frame_angular_momentum`. A bed at
    /// rest moves by the solve's residual within a frame, back and forth; over the frame it
    /// stays.
    pub fn end_frame(&mut self, bodies: &Bodies, frame_dt: f32) {
        let n = bodies.len();
        self.frame_start.resize(n, Vec3::ZERO);
        self.frame_rotation.resize(n, Vec3::ZERO);
        self.frame_velocity.clear();
        self.frame_omega.clear();
        self.frame_angular_momentum.clear();
        for i in 0..n {
            let v = (bodies.position[i] - self.frame_start[i]) / frame_dt;
            let w = self.frame_rotation[i] / frame_dt;
            self.frame_velocity.push(v);
            self.frame_omega.push(w);
            self.frame_angular_momentum.push(world_angular_momentum(
                bodies.orientation[i],
                bodies.inertia[i],
                w,
            ));
        }
    }

    /// Sleeping (Macklin et al. 2014's particle sleeping, by islands of bodies, as rigid-body
    /// engines sleep islands), before [`Self::end_frame`]. A free body that moved less than
    /// `limit` (diameters) over the frame, its centre and its particles' turn about it alike,
    /// counts a slow frame (any other frame restarts its count); it is slow once it has
    /// counted `frames` in a row. The free bodies that touch (the contact history's entries)
    /// form islands; an island whose bodies are all slow sleeps: each of its bodies is put
    /// back in the pose the frame found it in, with no velocity, and its particles' contact
    /// history as the frame found it. A bed at rest then moves back and forth within a frame
    /// by the solve's residual but not from frame to frame; an island with one body moving
    /// stays awake whole (a body put back beside one that was not would push it every frame),
    /// and a body that starts to move from rest moves more than `limit` in a frame and wakes
    /// its island. Returns how many bodies slept (their particles still need their poses'
    /// positions).
    pub fn sleep(&mut self, state: &mut State, limit: f32, frames: u32) -> usize {
        let State { bodies, particles } = state;
        let n = bodies.len();
        // Bodies added or removed: the counts start again.
        if self.slow_frames.len() != n {
            self.slow_frames.clear();
            self.slow_frames.resize(n, 0);
        }
        // Bodies or particles added or removed within the frame: nothing to compare with.
        let contacts = &mut particles.contacts;
        if n != self.frame_start.len() || contacts.len() != self.frame_start_contacts.len() {
            return 0;
        }
        let limit2 = limit * limit;
        let mut any_slow = false;
        for i in 0..n {
            if bodies.inv_mass[i] == 0.0 {
                continue;
            }
            // The farthest particle centre from the body's centre: sqrt(3/8) in a granule.
            let arm2 = if bodies.kind[i] == BodyKind::Granule {
                GRANULE_ARM2
            } else {
                let first = bodies.first_particle[i] as usize;
                let last = first + bodies.particle_count[i] as usize;
                particles.offset[first..last]
                    .iter()
                    .map(|o| o.length_squared())
                    .fold(0.0f32, f32::max)
            };
            let moved = (bodies.position[i] - self.frame_start[i]).length_squared();
            let turned = self.frame_rotation[i].length_squared() * arm2;
            self.slow_frames[i] = if moved < limit2 && turned < limit2 {
                self.slow_frames[i].saturating_add(1)
            } else {
                0
            };
            any_slow |= self.slow_frames[i] > frames;
        }
        if !any_slow {
            return 0;
        }
        // Islands: union-find over the contacts between free bodies.
        let island = &mut self.island;
        island.clear();
        island.extend(0..n as u32);
        fn root(island: &mut [u32], mut a: u32) -> u32 {
            while island[a as usize] != a {
                let up = island[island[a as usize] as usize];
                island[a as usize] = up;
                a = up;
            }
            a
        }
        for (p, &b) in particles.body.iter().enumerate() {
            if bodies.inv_mass[b as usize] == 0.0 {
                continue;
            }
            let (c, r) = contacts.of(p);
            for &q in &c.partner[r] {
                if is_boundary_partner(q) {
                    continue;
                }
                let other = particles.body[q as usize];
                if bodies.inv_mass[other as usize] == 0.0 {
                    continue;
                }
                let (x, y) = (root(island, b), root(island, other));
                if x != y {
                    island[x.max(y) as usize] = x.min(y);
                }
            }
        }
        // An island is awake where one of its bodies is not slow.
        let awake = &mut self.island_awake;
        awake.clear();
        awake.resize(n, false);
        for i in 0..n {
            if bodies.inv_mass[i] != 0.0 && self.slow_frames[i] <= frames {
                let r = root(island, i as u32) as usize;
                awake[r] = true;
            }
        }
        let mut slept = 0;
        self.asleep.clear();
        self.asleep.resize(contacts.len(), false);
        for i in 0..n {
            if bodies.inv_mass[i] == 0.0 || awake[root(island, i as u32) as usize] {
                continue;
            }
            bodies.position[i] = self.frame_start[i];
            bodies.orientation[i] = self.frame_start_orientation[i];
            bodies.velocity[i] = Vec3::ZERO;
            bodies.omega[i] = Vec3::ZERO;
            bodies.momentum[i] = Vec3::ZERO;
            bodies.angular_momentum[i] = Vec3::ZERO;
            let first = bodies.first_particle[i] as usize;
            let last = first + bodies.particle_count[i] as usize;
            self.asleep[first..last].fill(true);
            slept += 1;
        }
        if slept > 0 {
            contacts.restore(&self.frame_start_contacts, &self.asleep);
        }
        slept
    }

    fn resize(&mut self, bodies: usize, particles: usize) {
        self.start.resize(particles, Vec3::ZERO);
        self.pre_velocity.resize(particles, Vec4::ZERO);
        self.correction.resize(particles, Vec4::ZERO);
        self.angular.resize(particles, Vec4::ZERO);
        self.body_start.resize(bodies, Vec3::ZERO);
        self.body_start_orientation.resize(bodies, Quat::IDENTITY);
        self.body_pre_velocity.resize(bodies, Vec3::ZERO);
        self.body_pre_omega.resize(bodies, Vec3::ZERO);
        self.body_rotation.resize(bodies, Vec3::ZERO);
        self.body_inv_inertia.resize(bodies, Mat3::ZERO);
        self.body_iso_inertia.resize(bodies, -1.0);
        self.body_granule.resize(bodies, false);
    }
}

/// Substeps a frame takes: `min_substeps`, or as many as keep the fastest particle's travel
/// (its speed plus a frame of gravity, `speed_max`, sim units per second) under `max_travel`
/// per substep, at most `max_substeps`.
pub fn substeps_for(m: &PbdMaterial, speed_max: f32) -> u32 {
    let travel = speed_max * FRAME_DT / m.max_travel;
    let need = if travel.is_finite() {
        travel.ceil().clamp(1.0, m.max_substeps as f32) as u32
    } else {
        m.max_substeps
    };
    need.clamp(m.min_substeps, m.max_substeps)
}

/// Largest particle speed (sim units per second), `+inf` for a non-finite one: an
/// order-independent maximum.
pub fn max_particle_speed(velocities: &[Vec4]) -> f32 {
    velocities
        .par_chunks(4096)
        .map(|vs| {
            vs.iter().fold(0.0f32, |m, v| {
                let s = v.truncate().length_squared();
                if s.is_nan() { f32::INFINITY } else { m.max(s) }
            })
        })
        .reduce(|| 0.0, f32::max)
        .sqrt()
}

/// Predict: every free body keeps its start pose, takes gravity and the settling drag
/// (`drag` on the granules' velocities, 1 for none), and moves by its velocity over `dt`;
/// the scratch takes the pre-solve velocities, the start positions, the world inverse
/// inertia and a zero rotation. Frozen bodies keep their pose.
pub fn pbd_predict(dt: f32, gravity: Vec3, drag: f32, state: &mut State, scratch: &mut PbdScratch) {
    let b = &mut state.bodies;
    scratch.resize(b.len(), state.particles.len());
    b.position
        .par_chunks_mut(BODY_CHUNK)
        .zip(b.orientation.par_chunks_mut(BODY_CHUNK))
        .zip(b.velocity.par_chunks_mut(BODY_CHUNK))
        .zip(b.omega.par_chunks_mut(BODY_CHUNK))
        .zip(scratch.body_start.par_chunks_mut(BODY_CHUNK))
        .zip(scratch.body_start_orientation.par_chunks_mut(BODY_CHUNK))
        .zip(scratch.body_pre_velocity.par_chunks_mut(BODY_CHUNK))
        .zip(scratch.body_pre_omega.par_chunks_mut(BODY_CHUNK))
        .zip(scratch.body_rotation.par_chunks_mut(BODY_CHUNK))
        .zip(scratch.body_inv_inertia.par_chunks_mut(BODY_CHUNK))
        .zip(scratch.body_iso_inertia.par_chunks_mut(BODY_CHUNK))
        .zip(scratch.body_granule.par_chunks_mut(BODY_CHUNK))
        .enumerate()
        .for_each(
            |(c, (((((((((((x, q), v), w), x0), q0), v0), w0), rot), ii), iso), gran))| {
                let base = c * BODY_CHUNK;
                for k in 0..x.len() {
                    let i = base + k;
                    x0[k] = x[k];
                    q0[k] = q[k];
                    rot[k] = Vec3::ZERO;
                    gran[k] = b.kind[i] == BodyKind::Granule;
                    if b.inv_mass[i] == 0.0 {
                        ii[k] = Mat3::ZERO;
                        iso[k] = 0.0;
                        v0[k] = Vec3::ZERO;
                        w0[k] = Vec3::ZERO;
                        continue;
                    }
                    let body_ii = b.inv_inertia[i];
                    let d = body_ii.x_axis.x;
                    iso[k] = if body_ii == Mat3::from_diagonal(Vec3::splat(d)) {
                        d
                    } else {
                        -1.0
                    };
                    let r = Mat3::from_quat(q[k]);
                    ii[k] = r * body_ii * r.transpose();
                    let mut vel = v[k] + gravity * dt;
                    let mut om = w[k];
                    if drag != 1.0 && gran[k] {
                        vel *= drag;
                        om *= drag;
                    }
                    v[k] = vel;
                    w[k] = om;
                    v0[k] = vel;
                    w0[k] = om;
                    x[k] += vel * dt;
                    q[k] = rotate(q[k], om * dt);
                    rot[k] = om * dt;
                }
            },
        );
    // Particle start positions.
    scratch
        .start
        .par_chunks_mut(PARTICLE_CHUNK)
        .zip(state.particles.position.par_chunks(PARTICLE_CHUNK))
        .for_each(|(s, x)| {
            for (s, x) in s.iter_mut().zip(x) {
                *s = x.truncate();
            }
        });
}

/// A quaternion turned by the small rotation vector `theta` (first order, normalised).
#[inline]
fn rotate(q: Quat, theta: Vec3) -> Quat {
    let dq = Quat::from_xyzw(theta.x, theta.y, theta.z, 0.0) * q;
    Quat::from_xyzw(
        q.x + 0.5 * dq.x,
        q.y + 0.5 * dq.y,
        q.z + 0.5 * dq.z,
        q.w + 0.5 * dq.w,
    )
    .normalize()
}

/// Writes `f(body, R o)` for every particle into `out`, in parallel chunks: what a particle
/// takes from its body's pose (`R o` its offset turned by the body's orientation).
fn from_bodies<T: Send>(
    bodies: &Bodies,
    body: &[u32],
    offset: &[Vec3],
    out: &mut [T],
    f: impl Fn(usize, Vec3) -> T + Sync,
) {
    out.par_chunks_mut(PARTICLE_CHUNK)
        .enumerate()
        .for_each(|(chunk, xs)| {
            let base = chunk * PARTICLE_CHUNK;
            for (k, x) in xs.iter_mut().enumerate() {
                let i = base + k;
                let bi = body[i] as usize;
                *x = f(bi, bodies.orientation[bi] * offset[i]);
            }
        });
}

/// Particle positions from their bodies (`x = X + R o`, `w` the body id) as
/// [`super::kernels::particle_update`] computes them, without the velocities: the contact
/// iterations read positions only.
pub fn pbd_positions(state: &mut State) {
    let (b, p) = (&state.bodies, &mut state.particles);
    from_bodies(b, &p.body, &p.offset, &mut p.position, |bi, r| {
        (b.position[bi] + r).extend(bi as f32)
    });
}

/// Particle velocities from their bodies (`v = V + w x R o`) as
/// [`super::kernels::particle_update`] computes them, the positions left as they are: after
/// the last iteration's [`pbd_positions`] they are already the bodies' poses'.
pub fn pbd_particle_velocities(state: &mut State) {
    let (b, p) = (&state.bodies, &mut state.particles);
    from_bodies(b, &p.body, &p.offset, &mut p.velocity, |bi, r| {
        (b.velocity[bi] + b.omega[bi].cross(r)).extend(0.0)
    });
}

/// What the contact stages read of the bodies: centre, inverse mass and world inverse inertia.
#[derive(Debug, Clone, Copy)]
pub struct BodyView<'a> {
    /// Centres of mass.
    pub position: &'a [Vec3],
    /// Inverse masses (0 frozen).
    pub inv_mass: &'a [f32],
    /// World-frame inverse inertia of the substep (0 frozen).
    pub inv_inertia: &'a [Mat3],
    /// The inverse inertia where isotropic, -1 where not.
    pub iso_inertia: &'a [f32],
    /// Whether each body is a granule.
    pub granule: &'a [bool],
}

impl<'a> BodyView<'a> {
    /// The view of `bodies` with the substep's inverse inertia (world and isotropic) and
    /// granule flags.
    pub fn new(
        bodies: &'a Bodies,
        inv_inertia: &'a [Mat3],
        iso_inertia: &'a [f32],
        granule: &'a [bool],
    ) -> Self {
        Self {
            position: &bodies.position,
            inv_mass: &bodies.inv_mass,
            inv_inertia,
            iso_inertia,
            granule,
        }
    }

    /// Whether body `b` moves (a frozen body has inverse mass 0).
    #[inline(always)]
    fn free(&self, b: usize) -> bool {
        self.inv_mass[b] != 0.0
    }

    /// The inverse mass of body `b` along the direction `u` at `arm` from its centre,
    /// `1/m + (arm x u) . I^-1 (arm x u)` for a unit `u` (times `u2 = |u|^2` otherwise), with
    /// the moment arm's cross product.
    #[inline(always)]
    fn along(&self, b: usize, arm: Vec3, u: Vec3, u2: f32) -> (f32, Vec3) {
        let a = arm.cross(u);
        let iso = self.iso_inertia[b];
        let angular = if iso >= 0.0 {
            iso * a.length_squared()
        } else {
            a.dot(self.inv_inertia[b] * a)
        };
        (self.inv_mass[b] * u2 + angular, a)
    }
}

/// Accumulates one contact's correction `corr` of body `bi` at contact point `pc`, against a
/// partner body (with `scale`, the mass scaling of `bi`'s side) or a static boundary: the
/// impulse `|corr| / w` along `corr` with `w = w_i scale + w_j / scale`, the two bodies'
/// inverse masses along `corr` at `pc` ([`BodyView::along`]). Adds the impulse and its moment
/// about `bi`'s centre to `acc` and `ang`; returns its magnitude.
#[inline(always)]
fn impulse(
    bodies: &BodyView<'_>,
    bi: usize,
    pc: Vec3,
    corr: Vec3,
    other: Option<(usize, f32)>,
    acc: &mut Vec3,
    ang: &mut Vec3,
) -> f32 {
    let l2 = corr.length_squared();
    if !(l2 > 0.0) {
        return 0.0;
    }
    // With `corr` unnormalised, each inverse mass comes out times |corr|^2.
    let (wi, a) = bodies.along(bi, pc - bodies.position[bi], corr, l2);
    let (scale, w_other) = match other {
        Some((bj, scale)) => (
            scale,
            bodies.along(bj, pc - bodies.position[bj], corr, l2).0,
        ),
        None => (1.0, 0.0),
    };
    let w = wi * scale + w_other / scale;
    if w > 0.0 {
        // The impulse is `corr (scale / w_unit)`, its effect scaled by `scale` in the solve.
        let f = scale * l2 / w;
        *acc += corr * f;
        *ang += a * f;
        f * l2.sqrt()
    } else {
        0.0
    }
}

/// The tangential part of a contact's displacement `dp` (normal `n`), at most `mu lambda`
/// long. `lambda` is the contact's normal correction over the substep: its overlaps summed
/// over the iterations so far (what a Gauss-Seidel solve would have applied), so friction holds
/// as the iterations close the overlap. Friction removes it (static while `dp`'s tangential
/// part is under `mu lambda`, kinetic beyond: shortened by `mu lambda`); the contact carries it
/// to the next substep (a slipping contact keeps only what friction holds).
#[inline(always)]
fn capped_tangential(dp: Vec3, n: Vec3, lambda: f32, mu: f32) -> Vec3 {
    let t = dp - dp.dot(n) * n;
    let cap = mu * lambda;
    let l2 = t.length_squared();
    if l2 <= cap * cap {
        t
    } else {
        t * (cap / l2.sqrt())
    }
}

/// The displacement over the substep of the contact points of particle `i` (centre moved by
/// `di`, body turned by `rot_i`) and a partner (centre moved by `dj`, body turned by `rot_j`)
/// half a diameter from each centre along `n` (from the partner to `i`), relative, plus the
/// displacement the contact carries: rolling does not slip.
#[inline(always)]
fn pair_slip(di: Vec3, rot_i: Vec3, dj: Vec3, rot_j: Vec3, n: Vec3, carried: Vec3) -> Vec3 {
    let ri = rot_i.cross(-0.5 * n);
    let rj = rot_j.cross(0.5 * n);
    di + ri - (dj + rj) + carried
}

/// A granule particle's squared distance from the granule's centre (`3/8`).
const GRANULE_ARM2: f32 = 3.0 / 8.0;

/// Every boundary slot of [`for_each_boundary`]'s mask.
const ALL_BOUNDARIES: u8 = (1 << BOUNDARY_SLOTS) - 1;

/// Calls `f(slot, n, overlap, wall_velocity, mu)` for each boundary of a particle at `xi`
/// whose bit is set in `mask`: the bedrock under it (slot 0, normal from the surface's
/// gradient), each wall (slots 1-4) and a container within `reach` of touching (slot 5,
/// moving up at its lift speed). `n` pushes the particle off the boundary; the overlap is
/// positive in contact.
#[inline(always)]
fn for_each_boundary(
    params: &PbdParams,
    bounds: PbdBoundaries<'_>,
    xi: Vec3,
    reach: f32,
    mask: u8,
    mut f: impl FnMut(usize, Vec3, f32, Vec3, f32),
) {
    if mask == 0 {
        return;
    }
    let r = PARTICLE_RADIUS;
    if mask & 1 != 0
        && let Some((h, hx, hz)) = bounds.bedrock.sample(xi.x, xi.z)
    {
        let up = Vec3::new(-hx, 1.0, -hz).normalize();
        f(0, up, r - (xi.y - h) * up.y, Vec3::ZERO, params.mu_bed);
    }
    if mask & 0b11110 != 0
        && let Some(w) = bounds.walls
    {
        for (slot, (dist, n)) in [
            (xi.x - w.min[0], Vec3::X),
            (w.max[0] - xi.x, Vec3::NEG_X),
            (xi.z - w.min[1], Vec3::Z),
            (w.max[1] - xi.z, Vec3::NEG_Z),
        ]
        .into_iter()
        .enumerate()
        {
            if mask & (2 << slot) != 0 {
                f(1 + slot, n, r - dist, Vec3::ZERO, params.mu_wall);
            }
        }
    }
    if mask & 0b100000 != 0
        && let Some(cn) = bounds.container
        && let Some((pen, n)) = cn.contact(xi, r + reach)
    {
        // Its normal points to the wall.
        let wall = Vec3::new(0.0, cn.lift_speed, 0.0);
        f(5, -n, pen - reach, wall, cn.friction);
    }
}

/// One contact iteration: every particle of a free body sums its contacts' position
/// corrections (normal overlap and friction) as impulses on its body, each split by the two
/// bodies' inverse masses along the correction at the contact point (granule pairs
/// mass-scaled by height), in its list's order, then the bedrock, walls and container; writes
/// the impulse and the magnitudes' sum to `correction`, the moment and the largest magnitude
/// to `angular`. Frozen particles write zero.
pub fn pbd_contacts(
    params: &PbdParams,
    bounds: PbdBoundaries<'_>,
    positions: &[Vec4],
    start: &[Vec3],
    bodies: BodyView<'_>,
    body_rotation: &[Vec3],
    pairs: &mut [NearPairs],
    boundary_lambda: &mut [[f32; BOUNDARY_SLOTS]],
    boundary_shear: &[[Vec3; BOUNDARY_SLOTS]],
    boundary_near: &[u8],
    correction: &mut [Vec4],
    angular: &mut [Vec4],
) {
    let r = PARTICLE_RADIUS;
    correction
        .par_chunks_mut(CHUNK)
        .zip(angular.par_chunks_mut(CHUNK))
        .zip(pairs.par_iter_mut())
        .zip(boundary_lambda.par_chunks_mut(CHUNK))
        .zip(boundary_shear.par_chunks(CHUNK))
        .zip(boundary_near.par_chunks(CHUNK))
        .enumerate()
        .for_each(|(c, (((((out, out_ang), pr), blam), bsh), bnear))| {
            let base = c * CHUNK;
            for k in 0..out.len() {
                let i = base + k;
                let pi = positions[i];
                let bi = pi.w as usize;
                if !bodies.free(bi) {
                    out[k] = Vec4::ZERO;
                    out_ang[k] = Vec4::ZERO;
                    continue;
                }
                let xi = pi.truncate();
                let di = xi - start[i];
                let gi = bodies.granule[bi];
                let rot_i = body_rotation[bi];
                let mut acc = Vec3::ZERO;
                let mut ang = Vec3::ZERO;
                let mut count = 0.0f32;
                let mut peak = 0.0f32;
                for e in pr.of(k) {
                    let j = pr.partner[e];
                    let pj = positions[j as usize];
                    let d = xi - pj.truncate();
                    let d2 = d.length_squared();
                    if !(d2 < 1.0 && d2 > 0.0) {
                        continue;
                    }
                    let dist = d2.sqrt();
                    let n = d / dist;
                    let pen = 1.0 - dist;
                    let bj = pj.w as usize;
                    let scale = if params.mass_scaling != 0.0 && gi && bodies.granule[bj] {
                        (0.5 * params.mass_scaling * params.up.dot(d)).exp()
                    } else {
                        1.0
                    };
                    let dj = pj.truncate() - start[j as usize];
                    let dp = pair_slip(di, rot_i, dj, body_rotation[bj], n, pr.shear[e]);
                    let lambda = &mut pr.lambda[e];
                    *lambda += pen;
                    let corr = n * pen - capped_tangential(dp, n, *lambda, params.mu);
                    let pc = 0.5 * (xi + pj.truncate());
                    let m = impulse(&bodies, bi, pc, corr, Some((bj, scale)), &mut acc, &mut ang);
                    count += m;
                    peak = peak.max(m);
                }
                // Static boundaries take no correction: the particle's body takes it whole.
                let (bl, bu) = (&mut blam[k], &bsh[k]);
                for_each_boundary(
                    params,
                    bounds,
                    xi,
                    0.0,
                    bnear[k],
                    |slot, n, pen, wall, mu| {
                        if pen > 0.0 {
                            bl[slot] += pen;
                            let dp = di - wall * params.dt + rot_i.cross(-r * n) + bu[slot];
                            let corr = n * pen - capped_tangential(dp, n, bl[slot], mu);
                            let m =
                                impulse(&bodies, bi, xi - r * n, corr, None, &mut acc, &mut ang);
                            count += m;
                            peak = peak.max(m);
                        }
                    },
                );
                out[k] = acc.extend(count);
                out_ang[k] = ang.extend(peak);
            }
        });
}

/// Applies one iteration's corrections: each free body takes the impulses of all its
/// particles' contacts averaged ([`body_sum`]) and over-relaxed (translation by the impulse
/// over its mass, rotation by the moment through its world inverse inertia) and accumulates
/// the rotation of the substep. Returns the first body whose pose is not finite.
pub fn pbd_apply(relaxation: f32, state: &mut State, scratch: &mut PbdScratch) -> Option<u32> {
    let b = &mut state.bodies;
    let (corr, ang) = (&scratch.correction, &scratch.angular);
    let ii = &scratch.body_inv_inertia;
    b.position
        .par_chunks_mut(BODY_CHUNK)
        .zip(b.orientation.par_chunks_mut(BODY_CHUNK))
        .zip(scratch.body_rotation.par_chunks_mut(BODY_CHUNK))
        .enumerate()
        .map(|(c, ((x, q), rot))| {
            let base = c * BODY_CHUNK;
            let mut bad = None;
            for k in 0..x.len() {
                let i = base + k;
                if b.inv_mass[i] == 0.0 {
                    continue;
                }
                let first = b.first_particle[i] as usize;
                let n = b.particle_count[i] as usize;
                let Some((p, l)) = body_sum(&corr[first..first + n], &ang[first..first + n]) else {
                    continue;
                };
                let theta = ii[i] * l * relaxation;
                x[k] += p * (b.inv_mass[i] * relaxation);
                q[k] = rotate(q[k], theta);
                rot[k] += theta;
                if bad.is_none() && !(x[k].is_finite() && q[k].is_finite()) {
                    bad = Some(i as u32);
                }
            }
            bad
        })
        .reduce(|| None, |a, b| a.or(b))
}

/// A body's impulse and moment summed over its particles in order, averaged over its
/// effective contact count: the magnitudes' sum over the largest magnitude (Jacobi averaging
/// in which a contact counts by its share of the largest correction, so weak contacts beside a
/// strong one do not dilute it and opposed ones still balance); `None` without contacts.
#[inline]
fn body_sum(impulses: &[Vec4], moments: &[Vec4]) -> Option<(Vec3, Vec3)> {
    let mut p = Vec3::ZERO;
    let mut l = Vec3::ZERO;
    let mut total = 0.0f32;
    let mut peak = 0.0f32;
    for (c, a) in impulses.iter().zip(moments) {
        if c.w > 0.0 {
            p += c.truncate();
            l += a.truncate();
            total += c.w;
            peak = peak.max(a.w);
        }
    }
    // The effective count: the impulses' magnitudes summed over the largest.
    (total > 0.0).then(|| {
        let s = peak / total;
        (p * s, l * s)
    })
}

/// Velocities from the substep's displacement: `v = (X - X0) / dt`, `w = rotation / dt`;
/// momenta follow (`m v`, world inertia times `w`). The substep's rotation joins the frame's.
pub fn pbd_velocities(dt: f32, state: &mut State, scratch: &mut PbdScratch) {
    let inv_dt = 1.0 / dt;
    scratch
        .frame_rotation
        .resize(state.bodies.len(), Vec3::ZERO);
    for (f, r) in scratch
        .frame_rotation
        .iter_mut()
        .zip(&scratch.body_rotation)
    {
        *f += *r;
    }
    let (x0, rot) = (&scratch.body_start, &scratch.body_rotation);
    set_velocities(&mut state.bodies, |i, body, _, _| {
        Some(((body.position - x0[i]) * inv_dt, rot[i] * inv_dt))
    });
}

/// The world angular momentum of a body turned by `q` with body-frame inertia `inertia`
/// spinning at `w`: `R I R^T w`.
#[inline]
fn world_angular_momentum(q: Quat, inertia: Mat3, w: Vec3) -> Vec3 {
    let r = Mat3::from_quat(q);
    r * (inertia * (r.transpose() * w))
}

/// What [`set_velocities`] shows of a body besides its velocities.
struct BodyAt {
    position: Vec3,
    inv_mass: f32,
    particles: std::ops::Range<usize>,
}

/// Sets every free body's velocity and angular velocity to `f(index, body, v, w)` where it
/// gives one, with the momenta that follow (`m v`, world inertia times `w`), in parallel.
/// Returns the first body whose new velocity is not finite.
fn set_velocities(
    b: &mut Bodies,
    f: impl Fn(usize, &BodyAt, Vec3, Vec3) -> Option<(Vec3, Vec3)> + Sync,
) -> Option<u32> {
    let Bodies {
        position,
        orientation,
        momentum,
        angular_momentum,
        velocity,
        omega,
        mass,
        inv_mass,
        inertia,
        first_particle,
        particle_count,
        ..
    } = b;
    let (position, orientation, mass, inv_mass, inertia) = (
        &position[..],
        &orientation[..],
        &mass[..],
        &inv_mass[..],
        &inertia[..],
    );
    let (first_particle, particle_count) = (&first_particle[..], &particle_count[..]);
    velocity
        .par_chunks_mut(BODY_CHUNK)
        .zip(omega.par_chunks_mut(BODY_CHUNK))
        .zip(momentum.par_chunks_mut(BODY_CHUNK))
        .zip(angular_momentum.par_chunks_mut(BODY_CHUNK))
        .enumerate()
        .map(|(c, (((v, w), pm), l))| {
            let base = c * BODY_CHUNK;
            let mut bad = None;
            for k in 0..v.len() {
                let i = base + k;
                if inv_mass[i] == 0.0 {
                    continue;
                }
                let first = first_particle[i] as usize;
                let body = BodyAt {
                    position: position[i],
                    inv_mass: inv_mass[i],
                    particles: first..first + particle_count[i] as usize,
                };
                let Some((vn, wn)) = f(i, &body, v[k], w[k]) else {
                    continue;
                };
                v[k] = vn;
                w[k] = wn;
                pm[k] = vn * mass[i];
                l[k] = world_angular_momentum(orientation[i], inertia[i], wn);
                if bad.is_none() && !(vn.is_finite() && wn.is_finite()) {
                    bad = Some(i as u32);
                }
            }
            bad
        })
        .reduce(|| None, |a, b| a.or(b))
}

/// The particles' pre-solve velocities at their current offsets, from their bodies'
/// pre-solve velocities (frozen particles: zero).
pub fn pbd_pre_velocities(state: &State, scratch: &mut PbdScratch) {
    let b = &state.bodies;
    let p = &state.particles;
    let (v0, w0) = (&scratch.body_pre_velocity, &scratch.body_pre_omega);
    scratch
        .pre_velocity
        .par_chunks_mut(PARTICLE_CHUNK)
        .enumerate()
        .for_each(|(c, out)| {
            let base = c * PARTICLE_CHUNK;
            for k in 0..out.len() {
                let i = base + k;
                let bi = p.body[i] as usize;
                let r = p.position[i].truncate() - b.position[bi];
                out[k] = (v0[bi] + w0[bi].cross(r)).extend(0.0);
            }
        });
}

/// The velocity pass, over every contact touched in the substep's iterations (the positions
/// are final): a contact whose particles approached faster than the threshold before the
/// solve leaves at `-e` times that speed (`e` the restitution); a slower one keeps no more
/// separating speed than it had before the solve; the contact points' tangential relative
/// velocity loses up to `mu lambda / dt` (dynamic friction). Each change is an impulse split by
/// the two bodies' inverse masses along it at the contact point, written as in
/// [`pbd_contacts`]. In the same pass every particle writes its contact history
/// ([`ContactList`], which holds every contact): for each of these contacts, its partner and
/// its carried displacement ([`capped_tangential`]), in its pairs' order then the
/// boundaries'. Returns the contacts kept (pairs counted from both sides).
pub fn pbd_velocity_pass(
    params: &PbdParams,
    bounds: PbdBoundaries<'_>,
    state: &mut State,
    scratch: &mut PbdScratch,
) -> u64 {
    let r = PARTICLE_RADIUS;
    let dt = params.dt;
    // Dynamic friction (Mueller et al. 2020): the contact points' tangential relative velocity
    // `vt` loses up to `mu lambda / dt` (the normal correction's impulse per unit mass).
    let slide = |vt: Vec3, lambda: f32, mu: f32| {
        let l = vt.length();
        if lambda > 0.0 && l > 0.0 {
            -vt * (mu * lambda / (dt * l)).min(1.0)
        } else {
            Vec3::ZERO
        }
    };
    // The change of a touching contact's normal velocity `vn` (before the solve `vn_pre`): an
    // approach faster than the threshold leaves at `-e vn_pre`; a slower contact keeps no more
    // separation than it had before the solve (the overlap's correction adds none).
    let change = |vn_pre: f32, vn: f32| {
        if vn_pre < -params.restitution_threshold {
            -params.restitution * vn_pre - vn
        } else {
            (vn_pre.max(0.0) - vn).min(0.0)
        }
    };
    let PbdScratch {
        start,
        pre_velocity: pre,
        correction,
        angular,
        body_rotation: rot,
        body_inv_inertia,
        body_iso_inertia,
        body_granule,
        pairs,
        boundary_lambda,
        boundary_shear,
        ..
    } = scratch;
    let (start, pre, rot) = (&start[..], &pre[..], &rot[..]);
    let bodies = BodyView::new(
        &state.bodies,
        body_inv_inertia,
        body_iso_inertia,
        body_granule,
    );
    let omega = &state.bodies.omega[..];
    let p = &mut state.particles;
    let (positions, velocities) = (&p.position[..], &p.velocity[..]);
    correction
        .par_chunks_mut(CHUNK)
        .zip(angular.par_chunks_mut(CHUNK))
        .zip(pairs.par_iter())
        .zip(boundary_lambda.par_chunks(CHUNK))
        .zip(boundary_shear.par_chunks(CHUNK))
        .zip(p.contacts.chunks.par_iter_mut())
        .enumerate()
        .map(|(c, (((((out, out_ang), pr), blam), bsh), h))| {
            let base = c * CHUNK;
            h.clear();
            for k in 0..out.len() {
                let i = base + k;
                h.begin();
                let pi = positions[i];
                let bi = pi.w as usize;
                let mut acc = Vec3::ZERO;
                let mut ang = Vec3::ZERO;
                let mut count = 0.0f32;
                let mut peak = 0.0f32;
                if bodies.free(bi) {
                    let xi = pi.truncate();
                    let di = xi - start[i];
                    let rot_i = rot[bi];
                    let vi = velocities[i].truncate();
                    let wi_rot = omega[bi];
                    let ui = pre[i].truncate();
                    for e in pr.of(k) {
                        let j = pr.partner[e] as usize;
                        let pj = positions[j];
                        let d = xi - pj.truncate();
                        let d2 = d.length_squared();
                        if !(pr.lambda[e] > 0.0 && d2 > 0.0) {
                            continue;
                        }
                        let n = d / d2.sqrt();
                        let bj = pj.w as usize;
                        let dj = pj.truncate() - start[j];
                        let dp = pair_slip(di, rot_i, dj, rot[bj], n, pr.shear[e]);
                        h.push(j as u32, capped_tangential(dp, n, pr.lambda[e], params.mu));
                        let vn_pre = (ui - pre[j].truncate()).dot(n);
                        // Contact points half a diameter from each centre.
                        let v = vi + wi_rot.cross(-0.5 * n)
                            - (velocities[j].truncate() + omega[bj].cross(0.5 * n));
                        let vn = v.dot(n);
                        let dv =
                            n * change(vn_pre, vn) + slide(v - vn * n, pr.lambda[e], params.mu);
                        let pc = 0.5 * (xi + pj.truncate());
                        let m = impulse(&bodies, bi, pc, dv, Some((bj, 1.0)), &mut acc, &mut ang);
                        count += m;
                        peak = peak.max(m);
                    }
                    // The boundaries touched in the iterations.
                    let touched = blam[k]
                        .iter()
                        .enumerate()
                        .fold(0u8, |m, (s, &l)| if l > 0.0 { m | 1 << s } else { m });
                    for_each_boundary(params, bounds, xi, 0.5, touched, |slot, n, _, wall, mu| {
                        let lambda = blam[k][slot];
                        if lambda > 0.0 {
                            let dp = di - wall * dt + rot_i.cross(-r * n) + bsh[k][slot];
                            h.push(
                                BOUNDARY_PARTNERS[slot],
                                capped_tangential(dp, n, lambda, mu),
                            );
                            let v = vi + wi_rot.cross(-r * n) - wall;
                            let vn = v.dot(n);
                            let vn_pre = (ui - wall).dot(n);
                            let dv = n * change(vn_pre, vn) + slide(v - vn * n, lambda, mu);
                            let m = impulse(&bodies, bi, xi - r * n, dv, None, &mut acc, &mut ang);
                            count += m;
                            peak = peak.max(m);
                        }
                    });
                }
                out[k] = acc.extend(count);
                out_ang[k] = ang.extend(peak);
            }
            h.finish();
            h.partner.len() as u64
        })
        .sum()
}

/// Applies the velocity pass: each free body takes its contacts' velocity impulses averaged
/// ([`body_sum`], as [`pbd_apply`], without over-relaxation). Returns the first body whose
/// velocity is not finite.
pub fn pbd_apply_velocity(state: &mut State, scratch: &PbdScratch) -> Option<u32> {
    let ii = &scratch.body_inv_inertia;
    set_velocities(&mut state.bodies, |i, body, v, w| {
        let r = body.particles.clone();
        let (p, l) = body_sum(&scratch.correction[r.clone()], &scratch.angular[r])?;
        Some((v + p * body.inv_mass, w + ii[i] * l))
    })
}
