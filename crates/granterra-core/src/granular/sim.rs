//! The CPU reference stepper: one patch simulation, advanced 20 ms per frame in stable substeps.

use glam::{Quat, Vec3};
use serde::Serialize;

use super::boundary::{Bedrock, Container, Walls};
use super::grid::GridParams;
use super::kernels::{self, ContactCounts, LawInputs};
use super::material::{ContactParams, GranularModel, Material};
use super::neighbors::{self, NeighbourList};
use super::pbd::{self, BodyView, PbdBoundaries, PbdParams, PbdScratch};
use super::state::{Bodies, BodyKind, Particles, State};
use super::{FRAME_DT, GranularError};

/// How a patch simulation is set up (sim units unless named otherwise).
#[derive(Debug, Clone)]
pub struct SimConfig {
    /// Most bodies the sim can hold (fixed at creation).
    pub body_capacity: usize,
    /// Most particles the sim can hold (fixed at creation).
    pub particle_capacity: usize,
    /// Particle scale `s`, metres per sim unit (the particle diameter in metres).
    pub particle_scale_m: f32,
    /// World position of the sim origin, metres (`world = origin_m + s * sim`).
    pub origin_m: Vec3,
    /// Gravity in the world, m/s^2 (default `(0, -9.80665, 0)`); the sim uses `g / s`.
    pub gravity_m_s2: Vec3,
    /// Lower corner of the grid volume, sim units.
    pub bounds_min: Vec3,
    /// Upper corner of the grid volume, sim units.
    pub bounds_max: Vec3,
    /// The bedrock surface.
    pub bedrock: Bedrock,
    /// Optional walls closing the patch into a box.
    pub walls: Option<Walls>,
    /// The resolved material.
    pub material: Material,
}

/// Per-particle scratch of a simulation: the list build's coarse cell, sorted index and four
/// sorted arrays, the contact-grid cell, reference positions and list starts.
const SCRATCH_BYTES_PER_PARTICLE: usize = 4 + 4 + 16 + 4 + 16 + 4;

/// Per-frame statistics.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize)]
pub struct FrameStats {
    /// Frames stepped so far (including this one).
    pub frame: u64,
    /// Simulated time, seconds.
    pub sim_time_s: f64,
    /// Substeps taken this frame (0 while at rest).
    pub substeps: u32,
    /// Substeps per frame the material needs (the position-based model: this frame's).
    pub substeps_per_frame: u32,
    /// Contact passes this frame: one per substep for the DEM, iterations plus the velocity
    /// pass per substep for the position-based model (0 while at rest).
    pub passes: u32,
    /// Particles in the sim.
    pub particles: usize,
    /// Bodies in the sim.
    pub bodies: usize,
    /// Total kinetic energy (sim units) at the end of the frame.
    pub kinetic_energy: f64,
    /// Contacts in the last substep (pairs counted from both sides).
    pub contacts: u64,
    /// Contacts of the frame that had no free history slot (acted without history).
    pub history_overflow: u64,
    /// Whether the patch is at rest (not stepping).
    pub at_rest: bool,
    /// Whether the patch just came to rest in this frame.
    pub came_to_rest: bool,
}

/// What one call of [`GranularSim::step_substeps`] did: the substeps it took and, when it took
/// the last substep of a frame (or the patch rests), that frame's statistics.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize)]
pub struct SubstepSlice {
    /// Substeps taken by this call.
    pub substeps: u32,
    /// The frame that ended in this call (rest detection ran, the frame counter advanced).
    pub frame: Option<FrameStats>,
}

/// Energy of the sim in sim units (mass 1 per particle, sim lengths, seconds).
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize)]
pub struct Energy {
    /// Translational plus rotational kinetic energy.
    pub kinetic: f64,
    /// Gravitational potential energy `-m g . x`.
    pub potential: f64,
    /// Elastic energy stored in the normal overlaps, `(2/5) k_r xi^(5/2)` per contact, and in
    /// the tangential springs, `(1/2) k_s xi^(1/2) |u|^2`.
    pub elastic: f64,
}

impl Energy {
    /// Sum of all terms.
    pub fn total(&self) -> f64 {
        self.kinetic + self.potential + self.elastic
    }
}

/// One patch simulation on the CPU.
#[derive(Debug, Clone)]
pub struct GranularSim {
    config: SimConfig,
    state: State,
    params: ContactParams,
    grid: GridParams,
    gravity: Vec3,
    substeps: u32,
    frame: u64,
    time: f64,
    at_rest: bool,
    fault: Option<GranularError>,
    last_counts: ContactCounts,
    // Substeps of the frame in progress (stepped in slices) and their history overflow.
    frame_progress: u32,
    frame_overflow: u64,
    // Frames begun since the last granule was added (the settling drag's clock).
    settling_frame: u64,
    // Contact candidates (Verlet lists with a skin) and scratch.
    neighbours: NeighbourList,
    // A laboratory container (cylinder or gate), if any.
    container: Option<Container>,
    // The position-based stepper's scratch (empty for the DEM).
    pbd: PbdScratch,
    // The position-based model: the speed its frame's substeps were chosen for (the fastest
    // particle's plus a frame of gravity), sim units per second.
    frame_speed: f32,
}

impl SimConfig {
    /// Checks the numbers every backend needs: a valid material, a positive finite particle
    /// scale, and finite origin, gravity and bounds (each error names its field).
    pub fn validate_numbers(&self) -> Result<(), GranularError> {
        self.material.validate()?;
        let s = self.particle_scale_m;
        if !(s.is_finite() && s > 0.0) {
            return Err(GranularError::InvalidParameter {
                field: "particle_scale_m".into(),
                value: s,
                reason: "must be positive and finite",
            });
        }
        for (name, v) in [
            ("origin_m", self.origin_m),
            ("gravity_m_s2", self.gravity_m_s2),
            ("bounds_min", self.bounds_min),
            ("bounds_max", self.bounds_max),
        ] {
            if !v.is_finite() {
                return Err(GranularError::InvalidParameter {
                    field: name.into(),
                    value: f32::NAN,
                    reason: "must be finite",
                });
            }
        }
        Ok(())
    }
}

impl GranularSim {
    /// A sim with fixed capacities and no bodies yet.
    pub fn new(config: SimConfig) -> Result<Self, GranularError> {
        config.validate_numbers()?;
        let s = config.particle_scale_m;
        if config.particle_capacity > (1 << 24) {
            return Err(GranularError::CapacityExceeded {
                what: "particles",
                capacity: 1 << 24,
                requested: config.particle_capacity,
            });
        }
        let grid = GridParams::covering(config.bounds_min, config.bounds_max);
        let cells = grid.cell_count();
        if cells > (1 << 27) {
            return Err(GranularError::InvalidParameter {
                field: "bounds_max".into(),
                value: cells as f32,
                reason: "the grid volume exceeds 2^27 cells",
            });
        }
        let mut params = config.material.contact_params(s);
        // Lightest contact: two particles of mass 1 (objects may have lighter particles; see
        // `add_object`, which lowers the step when needed).
        let substeps = match config.material.model {
            GranularModel::Dem => {
                let dt = config.material.stable_dt(s, 0.5);
                (FRAME_DT / dt).ceil().max(1.0) as u32
            }
            GranularModel::Pbd => config.material.pbd.min_substeps,
        };
        params.dt = FRAME_DT / substeps as f32;
        let state = State::with_capacity(config.body_capacity, config.particle_capacity)?;
        Ok(Self {
            gravity: config.gravity_m_s2 / s,
            params,
            grid,
            substeps,
            frame: 0,
            time: 0.0,
            at_rest: false,
            fault: None,
            last_counts: ContactCounts::default(),
            frame_progress: 0,
            frame_overflow: 0,
            settling_frame: 0,
            neighbours: NeighbourList::new(
                config.bounds_min,
                config.bounds_max,
                neighbors::SKIN,
                config.particle_capacity,
            ),
            state,
            config,
            container: None,
            pbd: PbdScratch::default(),
            frame_speed: 0.0,
        })
    }

    fn resize_scratch(&mut self) {
        self.neighbours.invalidate();
    }

    /// Adds a granule at a sim position with a sim velocity; wakes the patch.
    pub fn add_granule(
        &mut self,
        position: Vec3,
        orientation: Quat,
        velocity: Vec3,
        frozen: bool,
    ) -> Result<u32, GranularError> {
        let id = self
            .state
            .add_granule(position, orientation, velocity, Vec3::ZERO, frozen)?;
        self.settling_frame = 0;
        self.resize_scratch();
        self.wake();
        Ok(id)
    }

    /// Adds granules `(position, orientation, velocity, frozen)` in order: the state of
    /// [`Self::add_granule`] for each in turn, with the neighbour lists invalidated and the
    /// patch woken once for all (waking clears every body's rest timer, so waking per granule
    /// made an upload quadratic in the patch's size). Stops at the first refused granule; the
    /// ones before it stay.
    pub fn add_granules(
        &mut self,
        granules: &[(Vec3, Quat, Vec3, bool)],
    ) -> Result<(), GranularError> {
        let mut result = Ok(());
        let mut added = 0usize;
        for &(position, orientation, velocity, frozen) in granules {
            if let Err(e) =
                self.state
                    .add_granule(position, orientation, velocity, Vec3::ZERO, frozen)
            {
                result = Err(e);
                break;
            }
            added += 1;
        }
        if added > 0 {
            self.settling_frame = 0;
            self.resize_scratch();
            self.wake();
        }
        result
    }

    /// Adds an object (one rigid body of many particles) with mass and body-frame inertia in
    /// sim units (particle mass 1), entering with a world velocity in m/s (divided by `s`);
    /// wakes the patch. If its particles are lighter than 1 the substep shrinks accordingly.
    pub fn add_object(
        &mut self,
        offsets: &[Vec3],
        mass: f32,
        inertia: glam::Mat3,
        position: Vec3,
        orientation: Quat,
        velocity_m_s: Vec3,
        angular_velocity: Vec3,
    ) -> Result<u32, GranularError> {
        let v = velocity_m_s / self.config.particle_scale_m;
        let id = self.state.add_body(
            BodyKind::Object,
            offsets,
            mass,
            inertia,
            position,
            orientation,
            v,
            angular_velocity,
            false,
        )?;
        let m_p = mass / offsets.len() as f32;
        if m_p < 1.0 && self.config.material.model == GranularModel::Dem {
            let s = self.config.particle_scale_m;
            let dt = self.config.material.stable_dt(s, 0.5 * m_p);
            let sub = (FRAME_DT / dt).ceil().max(1.0) as u32;
            if sub > self.substeps {
                self.substeps = sub;
                self.params.dt = FRAME_DT / sub as f32;
            }
        }
        self.resize_scratch();
        self.wake();
        Ok(id)
    }

    /// Sets a body's world velocity (m/s, divided by `s`); an object moving wakes the patch.
    pub fn set_body_velocity_m_s(
        &mut self,
        body: u32,
        velocity_m_s: Vec3,
    ) -> Result<(), GranularError> {
        let b = body as usize;
        if b >= self.state.bodies.len() {
            return Err(GranularError::NoSuchBody(body));
        }
        if !velocity_m_s.is_finite() {
            return Err(GranularError::InvalidParameter {
                field: "velocity".into(),
                value: f32::NAN,
                reason: "must be finite",
            });
        }
        let bodies = &mut self.state.bodies;
        if bodies.frozen[b] {
            return Ok(());
        }
        let v = velocity_m_s / self.config.particle_scale_m;
        bodies.velocity[b] = v;
        bodies.momentum[b] = v * bodies.mass[b];
        self.wake();
        Ok(())
    }

    /// Takes body `body` and its particles out of the simulation ([`State::remove_body`]: the
    /// bodies after it move down one id, their particles down by its particle count, contact
    /// histories follow and forget it); it no longer collides or steps. The neighbour lists
    /// are rebuilt at the next substep and the patch wakes (the sand it pressed on may move).
    /// Returns its first particle and particle count (as they were). The substep stays as
    /// short as the body made it.
    pub fn remove_body(&mut self, body: u32) -> Result<(usize, usize), GranularError> {
        let r = self.state.remove_body(body)?;
        self.resize_scratch();
        self.wake();
        Ok(r)
    }

    /// Wakes a patch at rest: stepping resumes from exactly the stored state (only the rest
    /// timers restart).
    pub fn wake(&mut self) {
        self.at_rest = false;
        self.state.bodies.rest_time.fill(0.0);
    }

    /// Replaces the walls (e.g. opens a box of walls in a laboratory set-up); wakes the patch.
    pub fn set_walls(&mut self, walls: Option<Walls>) {
        self.config.walls = walls;
        self.wake();
    }

    /// Places, moves or removes a laboratory container (its wall's lower edge raised to lift
    /// it off the sand); wakes the patch.
    pub fn set_container(&mut self, container: Option<Container>) {
        self.container = container;
        self.wake();
    }

    /// The laboratory container, if any.
    pub fn container(&self) -> Option<&Container> {
        self.container.as_ref()
    }

    /// Whether the patch is at rest (frames do not step).
    pub fn at_rest(&self) -> bool {
        self.at_rest
    }

    /// The fault that stopped the sim, if any.
    pub fn fault(&self) -> Option<&GranularError> {
        self.fault.as_ref()
    }

    /// Bodies and particles.
    pub fn state(&self) -> &State {
        &self.state
    }

    /// Mutable bodies and particles (for set-ups and tests; particle positions follow the bodies
    /// at the next substep, see [`Self::sync_particles`]).
    pub fn state_mut(&mut self) -> &mut State {
        self.neighbours.forget_motion();
        &mut self.state
    }

    /// Recomputes particle positions and velocities from the bodies.
    pub fn sync_particles(&mut self) {
        self.neighbours.forget_motion();
        kernels::update_particles(&mut self.state);
    }

    /// The configuration.
    pub fn config(&self) -> &SimConfig {
        &self.config
    }
    /// Contact constants in sim units, with the substep.
    pub fn contact_params(&self) -> &ContactParams {
        &self.params
    }
    /// Grid geometry.
    pub fn grid(&self) -> &GridParams {
        &self.grid
    }
    /// Gravity in sim units per second squared.
    pub fn gravity(&self) -> Vec3 {
        self.gravity
    }
    /// Substeps per 20 ms frame (the position-based model: of the current or last frame).
    pub fn substeps_per_frame(&self) -> u32 {
        self.substeps
    }
    /// Contact passes of one substep: 1 for the DEM, the iterations and the velocity pass for
    /// the position-based model.
    pub fn passes_per_substep(&self) -> u32 {
        match self.config.material.model {
            GranularModel::Dem => 1,
            GranularModel::Pbd => self.config.material.pbd.passes_per_substep(),
        }
    }
    /// Substep, seconds.
    pub fn dt(&self) -> f32 {
        self.params.dt
    }
    /// Frames stepped.
    pub fn frame(&self) -> u64 {
        self.frame
    }
    /// Simulated seconds.
    pub fn sim_time_s(&self) -> f64 {
        self.time
    }
    /// Bytes a simulation of `bodies` and `particles` capacity holds at least: its state
    /// and per-particle scratch ([`GranularSim::bytes`] without the grid and the neighbour
    /// lists, which grow with its bounds and contacts).
    pub fn min_bytes_at_capacity(bodies: usize, particles: usize) -> usize {
        bodies
            .saturating_mul(Bodies::BYTES_PER_BODY)
            .saturating_add(
                particles
                    .saturating_mul(Particles::BYTES_PER_PARTICLE + SCRATCH_BYTES_PER_PARTICLE),
            )
    }

    /// Bytes of all buffers (state and scratch) at capacity, with the neighbour lists as
    /// allocated now (reserved at creation; more only where a chunk outgrew its reserve).
    pub fn bytes(&self) -> usize {
        Self::min_bytes_at_capacity(
            self.state.bodies.capacity(),
            self.state.particles.capacity(),
        ) + 4 * kernels::SORTED_PAD * 4
            + (self.neighbours.grid().cell_count() * 3 + 1) * 4
            + self.neighbours.list_bytes()
            + self.pbd.bytes()
            + self.state.particles.contacts.bytes()
    }

    /// The contact candidates: Verlet neighbour lists (see [`super::neighbors`]).
    pub fn neighbours(&self) -> &NeighbourList {
        &self.neighbours
    }

    /// Sets the skin of the neighbour lists (sim units, default [`neighbors::SKIN`]; 0 rebuilds
    /// them every substep that anything moved). Only speed depends on it: the contact pass
    /// gives bit-identical results for any skin.
    pub fn set_neighbour_skin(&mut self, skin: f32) -> Result<(), GranularError> {
        if !(skin.is_finite() && (0.0..=4.0).contains(&skin)) {
            return Err(GranularError::InvalidParameter {
                field: "neighbour_skin".into(),
                value: skin,
                reason: "must be finite and between 0 and 4 diameters",
            });
        }
        self.neighbours = NeighbourList::new(
            self.config.bounds_min,
            self.config.bounds_max,
            skin,
            self.config.particle_capacity,
        );
        Ok(())
    }

    /// One substep of the sim's model: [`Self::dem_substep`] or [`Self::pbd_substep`]. A
    /// non-finite body state stops the sim with a fault.
    pub fn substep(&mut self) -> Result<ContactCounts, GranularError> {
        if let Some(f) = &self.fault {
            return Err(GranularError::Faulted(Box::new(f.clone())));
        }
        let r = match self.config.material.model {
            GranularModel::Dem => self.dem_substep(),
            GranularModel::Pbd => self.pbd_substep(),
        };
        if let Err(e @ GranularError::NonFinite { .. }) = &r {
            self.fault = Some(e.clone());
        }
        r
    }

    /// One position-based substep of `dt` (see [`super::pbd`]): predict, the neighbour lists
    /// and the substep's near pairs, `iterations` contact iterations, velocities from the
    /// displacement, the velocity pass with the contact history.
    fn pbd_substep(&mut self) -> Result<ContactCounts, GranularError> {
        let m = self.config.material;
        let dt = self.params.dt;
        let factor = m
            .settling
            .factor(self.settling_frame, dt, self.config.particle_scale_m);
        let g = self.gravity;
        let params = PbdParams::new(&m, g, dt);
        let bounds = PbdBoundaries {
            bedrock: &self.config.bedrock,
            walls: self.config.walls.as_ref(),
            container: self.container.as_ref(),
        };
        let st = &mut self.state;
        let sc = &mut self.pbd;
        pbd::pbd_predict(dt, g, factor, st, sc);
        pbd::pbd_positions(st);
        self.neighbours.update(&st.particles.position);
        let margin = pbd::near_margin(self.frame_speed * dt, self.neighbours.skin());
        sc.load(
            &params,
            bounds,
            &self.neighbours,
            &st.particles.position,
            margin,
            &st.particles.contacts,
        );
        let fault = |body| GranularError::NonFinite {
            frame: self.frame,
            body,
        };
        for _ in 0..m.pbd.iterations {
            let p = &st.particles;
            pbd::pbd_contacts(
                &params,
                bounds,
                &p.position,
                &sc.start,
                BodyView::new(
                    &st.bodies,
                    &sc.body_inv_inertia,
                    &sc.body_iso_inertia,
                    &sc.body_granule,
                ),
                &sc.body_rotation,
                &mut sc.pairs,
                &mut sc.boundary_lambda,
                &sc.boundary_shear,
                &sc.boundary_near,
                &mut sc.correction,
                &mut sc.angular,
            );
            if let Some(b) = pbd::pbd_apply(params.relaxation, st, sc) {
                return Err(fault(b));
            }
            pbd::pbd_positions(st);
        }
        pbd::pbd_velocities(dt, st, sc);
        pbd::pbd_particle_velocities(st);
        pbd::pbd_pre_velocities(st, sc);
        let contacts = pbd::pbd_velocity_pass(&params, bounds, st, sc);
        if let Some(b) = pbd::pbd_apply_velocity(st, sc) {
            return Err(fault(b));
        }
        pbd::pbd_particle_velocities(st);
        self.time += dt as f64;
        Ok(ContactCounts {
            contacts,
            ..ContactCounts::default()
        })
    }

    /// One DEM substep: neighbour lists (rebuilt only when some particle moved more than half
    /// the skin since the last build), contact forces, body reduce, integrate, particle update.
    fn dem_substep(&mut self) -> Result<ContactCounts, GranularError> {
        let st = &mut self.state;
        let p = &mut st.particles;
        let b = &mut st.bodies;
        self.neighbours.update(&p.position);
        let law = LawInputs {
            params: &self.params,
            positions: &p.position,
            velocities: &p.velocity,
            body_omega: &b.omega,
            body_inv_mass: &b.inv_mass,
            bedrock: &self.config.bedrock,
            walls: self.config.walls.as_ref(),
            container: self.container.as_ref(),
        };
        let counts = kernels::contact_forces_listed(
            &law,
            &self.neighbours,
            &mut p.force,
            &mut p.torque,
            &mut p.history,
        );
        // Body reduce and integrate in one pass (bit-identical to the two stages); frozen
        // bodies (inverse mass 0) are skipped, gravity included.
        let settling = &self.config.material.settling;
        let factor = settling.factor(
            self.settling_frame,
            self.params.dt,
            self.config.particle_scale_m,
        );
        let drag = (factor != 1.0).then_some(kernels::GranuleDrag {
            factor,
            particle_count: &b.particle_count,
        });
        let bad = kernels::body_reduce_integrate_damped(
            self.params.dt,
            drag,
            self.gravity,
            &b.first_particle,
            &b.particle_count,
            &b.mass,
            &b.inv_mass,
            &b.inv_inertia,
            &p.position,
            &p.force,
            &p.torque,
            &mut b.position,
            &mut b.orientation,
            &mut b.momentum,
            &mut b.angular_momentum,
            &mut b.velocity,
            &mut b.omega,
        );
        if let Some(body) = bad {
            return Err(GranularError::NonFinite {
                frame: self.frame,
                body,
            });
        }
        // Particle update fused with the next substep's displacement and cell pass.
        self.neighbours.particle_update(
            &p.body,
            &p.offset,
            &b.position,
            &b.orientation,
            &b.velocity,
            &b.omega,
            &mut p.position,
            &mut p.velocity,
        );
        self.time += self.params.dt as f64;
        Ok(counts)
    }

    /// Advances one 20 ms frame (no change while at rest) and runs rest detection. A frame
    /// begun by [`Self::step_substeps`] is finished (its remaining substeps only).
    pub fn step_frame(&mut self) -> Result<FrameStats, GranularError> {
        loop {
            if let Some(f) = self.step_substeps(u32::MAX)?.frame {
                return Ok(f);
            }
        }
    }

    /// Takes at most `max` substeps of the current frame; when the frame's last substep is
    /// taken (or the patch rests, which takes none) the frame ends as in [`Self::step_frame`]:
    /// rest detection runs and its statistics come back in [`SubstepSlice::frame`]. Never
    /// crosses a frame boundary, so a frame stepped in slices of any size is bit-identical to
    /// one `step_frame`. `max == 0` does nothing.
    pub fn step_substeps(&mut self, max: u32) -> Result<SubstepSlice, GranularError> {
        if let Some(f) = &self.fault {
            return Err(GranularError::Faulted(Box::new(f.clone())));
        }
        if max == 0 {
            return Ok(SubstepSlice::default());
        }
        if self.frame_progress == 0 {
            self.frame += 1;
            self.settling_frame += 1;
            if self.config.material.model == GranularModel::Pbd && !self.at_rest {
                let pm = &self.config.material.pbd;
                let v = pbd::max_particle_speed(&self.state.particles.velocity)
                    + self.gravity.length() * FRAME_DT;
                self.frame_speed = v;
                self.substeps = pbd::substeps_for(pm, v);
                self.params.dt = FRAME_DT / self.substeps as f32;
            }
            if self.config.material.model == GranularModel::Pbd {
                let sleeping = self.config.material.pbd.sleep_speed > 0.0;
                let contacts = &self.state.particles.contacts;
                self.pbd
                    .begin_frame(&self.state.bodies, sleeping.then_some(contacts));
            }
        }
        let mut taken = 0;
        if !self.at_rest {
            let n = self.substeps.saturating_sub(self.frame_progress).min(max);
            for _ in 0..n {
                let c = self.substep()?;
                self.frame_overflow += c.history_overflow;
                self.last_counts = c;
                self.frame_progress += 1;
                taken += 1;
            }
            if self.frame_progress < self.substeps {
                return Ok(SubstepSlice {
                    substeps: taken,
                    frame: None,
                });
            }
        } else {
            // Keep the frame clock in step with the world while resting.
            self.time += FRAME_DT as f64;
        }
        let mut stats = FrameStats {
            substeps_per_frame: self.substeps,
            particles: self.state.particles.len(),
            bodies: self.state.bodies.len(),
            substeps: self.frame_progress,
            passes: self.frame_progress * self.passes_per_substep(),
            history_overflow: self.frame_overflow,
            ..Default::default()
        };
        self.frame_progress = 0;
        self.frame_overflow = 0;
        let m = &self.config.material;
        if m.model == GranularModel::Pbd && stats.substeps > 0 && m.pbd.sleep_speed > 0.0 {
            let limit = m.sleep_speed_sim(self.config.particle_scale_m) * FRAME_DT;
            if self.pbd.sleep(
                &mut self.state,
                limit,
                (m.rest_time_s / FRAME_DT).ceil() as u32,
            ) > 0
            {
                kernels::update_particles(&mut self.state);
            }
        }
        let b = &mut self.state.bodies;
        let rest_speed = m.rest_speed_sim(self.config.particle_scale_m);
        let (ke, all) = match m.model {
            GranularModel::Dem => kernels::rest_detect(
                FRAME_DT,
                rest_speed,
                m.rest_time_s,
                &b.mass,
                &b.inv_mass,
                &b.velocity,
                &b.omega,
                &b.angular_momentum,
                &mut b.rest_time,
            ),
            // The position-based model rests by its bodies' motion over the frame; the
            // kinetic energy reported is the bodies' own.
            GranularModel::Pbd => {
                let sc = &mut self.pbd;
                sc.end_frame(b, FRAME_DT);
                let (_, all) = kernels::rest_detect(
                    FRAME_DT,
                    rest_speed,
                    m.rest_time_s,
                    &b.mass,
                    &b.inv_mass,
                    &sc.frame_velocity,
                    &sc.frame_omega,
                    &sc.frame_angular_momentum,
                    &mut b.rest_time,
                );
                (kernels::kinetic_energy(b), all)
            }
        };
        if !self.at_rest && all && !b.is_empty() {
            self.at_rest = true;
            stats.came_to_rest = true;
        }
        stats.frame = self.frame;
        stats.sim_time_s = self.time;
        stats.kinetic_energy = ke;
        stats.contacts = self.last_counts.contacts;
        stats.at_rest = self.at_rest;
        Ok(SubstepSlice {
            substeps: taken,
            frame: Some(stats),
        })
    }

    /// Substeps of the frame in progress already taken by [`Self::step_substeps`] (0 between
    /// frames).
    pub fn frame_progress(&self) -> u32 {
        self.frame_progress
    }

    /// Energy of the current state (kinetic, gravitational, elastic); the elastic term needs a
    /// contact pass, so this is a diagnostic, not a per-substep quantity.
    pub fn energy(&self) -> Energy {
        let b = &self.state.bodies;
        let p = &self.state.particles;
        let mut e = Energy::default();
        for i in 0..b.len() {
            if b.inv_mass[i] == 0.0 {
                continue;
            }
            e.kinetic += (0.5 * b.mass[i] * b.velocity[i].length_squared()) as f64
                + (0.5 * b.omega[i].dot(b.angular_momentum[i])) as f64;
            e.potential -= (b.mass[i] * self.gravity.dot(b.position[i])) as f64;
        }
        // Elastic: brute force over the grid neighbourhood, each pair once.
        let c = &self.params;
        let d = 2.0 * c.radius;
        let hertz = |xi: f32| (0.4 * c.k_r * xi * xi * xi.sqrt()) as f64;
        let n = p.len();
        let mut order: Vec<usize> = (0..n).collect();
        order.sort_by(|&a, &b2| p.position[a].x.total_cmp(&p.position[b2].x));
        for (ai, &i) in order.iter().enumerate() {
            let pi = p.position[i];
            for &j in &order[ai + 1..] {
                let pj = p.position[j];
                if pj.x - pi.x >= d {
                    break;
                }
                if pj.w == pi.w {
                    continue;
                }
                let dist = (pj.truncate() - pi.truncate()).length();
                if dist < d {
                    e.elastic += hertz(d - dist);
                }
            }
            let x = pi.truncate();
            if let Some((h, hx, hz)) = self.config.bedrock.sample(x.x, x.z) {
                let up = Vec3::new(-hx, 1.0, -hz).normalize();
                let xi = c.radius - (x.y - h) * up.y;
                if xi > 0.0 {
                    e.elastic += hertz(xi);
                }
            }
            if let Some(w) = &self.config.walls {
                for dist in [
                    x.x - w.min[0],
                    w.max[0] - x.x,
                    x.z - w.min[1],
                    w.max[1] - x.z,
                ] {
                    let xi = c.radius - dist;
                    if xi > 0.0 {
                        e.elastic += hertz(xi);
                    }
                }
            }
            if let Some((xi, _)) = self.container.as_ref().and_then(|k| k.contact(x, c.radius)) {
                e.elastic += hertz(xi);
            }
        }
        if c.spring != 0 {
            // Each particle stores its side of a pair's spring: half each for pairs.
            let h = &p.history;
            for k in 0..n * super::state::HISTORY_SLOTS {
                let partner = h.partner[k];
                if partner == super::state::NO_PARTNER {
                    continue;
                }
                let (half, r_roll) = if super::state::is_boundary_partner(partner) {
                    (1.0, c.radius)
                } else {
                    (0.5, 0.5 * c.radius)
                };
                // xi^(1/2) of that contact is not stored; bound it by the reference overlap.
                // The rolling spring is the shear spring times R*^2.
                let ks = c.k_s * self.config.material.reference_overlap.sqrt();
                let u2 = h.shear[k].length_squared() + r_roll * r_roll * h.roll[k].length_squared();
                e.elastic += half * 0.5 * (ks * u2) as f64;
            }
        }
        e
    }

    /// World position (metres) of a sim position.
    pub fn to_world(&self, sim: Vec3) -> Vec3 {
        self.config.origin_m + sim * self.config.particle_scale_m
    }
}
