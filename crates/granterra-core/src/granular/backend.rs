//! The interface between the terrain manager and a particle backend (CPU here, wgpu in
//! granterra-gpu): allocate capacity, upload chunks of bodies, step frames, read back, stats.

use glam::{Mat3, Quat, Vec3};
use serde::Serialize;

use super::GranularError;
use super::sim::{FrameStats, GranularSim, SimConfig, SubstepSlice};
use super::state::{BodyKind, GRANULE_PARTICLES};

/// One body to upload (sim units; velocities already divided by the particle scale).
#[derive(Debug, Clone, PartialEq)]
pub enum BodyInit {
    /// A granule.
    Granule {
        /// Centroid.
        position: Vec3,
        /// Orientation.
        orientation: Quat,
        /// Linear velocity.
        velocity: Vec3,
        /// Frozen boundary granule (collides, never moves).
        frozen: bool,
    },
    /// An object: particles at body-frame offsets, mass and body-frame inertia from outside.
    Object {
        /// Particle offsets from the centre of mass, body frame.
        offsets: Vec<Vec3>,
        /// Mass (particle mass 1).
        mass: f32,
        /// Inertia tensor, body frame.
        inertia: Mat3,
        /// Centre of mass.
        position: Vec3,
        /// Orientation.
        orientation: Quat,
        /// Linear velocity in m/s (world; the backend divides by the particle scale).
        velocity_m_s: Vec3,
        /// Angular velocity, rad/s.
        angular_velocity: Vec3,
    },
}

/// A chunk of bodies uploaded in one go (the manager spreads a patch over several frames).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct UploadChunk {
    /// The bodies, appended in order.
    pub bodies: Vec<BodyInit>,
}

/// State of one body as read back (sim units).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct BodyState {
    /// Granule or object.
    pub kind: BodyKind,
    /// Centre of mass.
    pub position: [f32; 3],
    /// Orientation quaternion (x, y, z, w).
    pub orientation: [f32; 4],
    /// Linear velocity.
    pub velocity: [f32; 3],
    /// Angular velocity.
    pub angular_velocity: [f32; 3],
    /// Whether the body is frozen.
    pub frozen: bool,
}

/// Statistics of a backend.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize)]
pub struct BackendStats {
    /// Particles uploaded.
    pub particles: usize,
    /// Bodies uploaded.
    pub bodies: usize,
    /// Substeps per 20 ms frame.
    pub substeps_per_frame: u32,
    /// Kinetic energy at the end of the last frame (sim units).
    pub kinetic_energy: f64,
    /// Whether the patch is at rest.
    pub at_rest: bool,
    /// Bytes of all buffers at capacity.
    pub bytes: usize,
}

/// A particle backend.
pub trait GranularBackend {
    /// Allocates a simulation with fixed capacity (replacing any previous one).
    fn allocate(&mut self, config: SimConfig) -> Result<(), GranularError>;
    /// Appends a chunk of bodies (refused beyond capacity).
    fn upload(&mut self, chunk: &UploadChunk) -> Result<(), GranularError>;
    /// Advances one 20 ms frame.
    fn step_frame(&mut self) -> Result<FrameStats, GranularError>;
    /// Takes at most `max` substeps of the current frame, ending the frame (rest detection,
    /// frame counter, statistics in [`SubstepSlice::frame`]) when its last substep is taken;
    /// never crosses a frame boundary, and `max == 0` does nothing. The manager slices
    /// conversion work with it. The default cannot slice: it steps one whole frame.
    fn step_substeps(&mut self, max: u32) -> Result<SubstepSlice, GranularError> {
        if max == 0 {
            return Ok(SubstepSlice::default());
        }
        let f = self.step_frame()?;
        Ok(SubstepSlice {
            substeps: f.substeps,
            frame: Some(f),
        })
    }
    /// Takes body `body` and its particles out of the running simulation (an object leaving
    /// its patch): it no longer collides or steps, and the bodies after it move down one id
    /// (their particles down by its particle count). The default cannot:
    /// [`GranularError::Unsupported`].
    fn remove_body(&mut self, body: u32) -> Result<(), GranularError> {
        let _ = body;
        Err(GranularError::Unsupported(
            "removing a body from a running simulation",
        ))
    }
    /// Whether [`GranularBackend::adopt`] works here: a patch can then be converted and
    /// settled on a worker thread in a CPU simulation of its own and handed over settled (the
    /// manager's `ConversionBudget::settle_thread`). The default cannot: the manager settles
    /// such a backend in its own frames (the GPU one settles on the GPU).
    fn can_adopt(&self) -> bool {
        false
    }
    /// Makes `settled` (a CPU simulation allocated with the configuration this backend would
    /// be given, its bodies uploaded and stepped) this backend's simulation, replacing any
    /// allocated one. The default cannot: [`GranularError::Unsupported`].
    fn adopt(&mut self, settled: CpuBackend) -> Result<(), GranularError> {
        drop(settled);
        Err(GranularError::Unsupported(
            "adopting a simulation settled on the CPU",
        ))
    }
    /// Wakes a patch at rest (an object entered or moved).
    fn wake(&mut self) -> Result<(), GranularError>;
    /// Reads back particle positions (sim units) into `out` (cleared first).
    fn read_positions(&mut self, out: &mut Vec<[f32; 3]>) -> Result<(), GranularError>;
    /// Reads back body states into `out` (cleared first).
    fn read_bodies(&mut self, out: &mut Vec<BodyState>) -> Result<(), GranularError>;
    /// Current statistics.
    fn stats(&self) -> BackendStats;
}

/// The CPU reference backend: a [`GranularSim`] behind the trait.
#[derive(Debug, Default)]
pub struct CpuBackend {
    sim: Option<GranularSim>,
    last_ke: f64,
}

impl CpuBackend {
    /// A backend with nothing allocated.
    pub fn new() -> Self {
        Self::default()
    }
    /// The simulation, once allocated.
    pub fn sim(&self) -> Option<&GranularSim> {
        self.sim.as_ref()
    }
    fn sim_mut(&mut self) -> Result<&mut GranularSim, GranularError> {
        self.sim.as_mut().ok_or(GranularError::NotAllocated)
    }
}

impl GranularBackend for CpuBackend {
    fn allocate(&mut self, config: SimConfig) -> Result<(), GranularError> {
        self.sim = Some(GranularSim::new(config)?);
        Ok(())
    }

    fn upload(&mut self, chunk: &UploadChunk) -> Result<(), GranularError> {
        let sim = self.sim_mut()?;
        // Check the whole chunk against capacity first so a refused chunk adds nothing.
        let st = sim.state();
        let nb = st.bodies.len() + chunk.bodies.len();
        let np = st.particles.len()
            + chunk
                .bodies
                .iter()
                .map(|b| match b {
                    BodyInit::Granule { .. } => GRANULE_PARTICLES,
                    BodyInit::Object { offsets, .. } => offsets.len(),
                })
                .sum::<usize>();
        if nb > st.bodies.capacity() {
            return Err(GranularError::CapacityExceeded {
                what: "bodies",
                capacity: st.bodies.capacity(),
                requested: nb,
            });
        }
        if np > st.particles.capacity() {
            return Err(GranularError::CapacityExceeded {
                what: "particles",
                capacity: st.particles.capacity(),
                requested: np,
            });
        }
        // Runs of granules go in together (one wake per run, not per granule).
        let mut run: Vec<(Vec3, Quat, Vec3, bool)> = Vec::new();
        for b in &chunk.bodies {
            match b {
                BodyInit::Granule {
                    position,
                    orientation,
                    velocity,
                    frozen,
                } => {
                    run.push((*position, *orientation, *velocity, *frozen));
                }
                BodyInit::Object {
                    offsets,
                    mass,
                    inertia,
                    position,
                    orientation,
                    velocity_m_s,
                    angular_velocity,
                } => {
                    sim.add_granules(&run)?;
                    run.clear();
                    sim.add_object(
                        offsets,
                        *mass,
                        *inertia,
                        *position,
                        *orientation,
                        *velocity_m_s,
                        *angular_velocity,
                    )?;
                }
            }
        }
        sim.add_granules(&run)
    }

    fn step_frame(&mut self) -> Result<FrameStats, GranularError> {
        let s = self.sim_mut()?.step_frame()?;
        self.last_ke = s.kinetic_energy;
        Ok(s)
    }

    fn step_substeps(&mut self, max: u32) -> Result<SubstepSlice, GranularError> {
        let s = self.sim_mut()?.step_substeps(max)?;
        if let Some(f) = &s.frame {
            self.last_ke = f.kinetic_energy;
        }
        Ok(s)
    }

    fn remove_body(&mut self, body: u32) -> Result<(), GranularError> {
        self.sim_mut()?.remove_body(body)?;
        Ok(())
    }

    fn can_adopt(&self) -> bool {
        true
    }

    fn adopt(&mut self, settled: CpuBackend) -> Result<(), GranularError> {
        if settled.sim.is_none() {
            return Err(GranularError::NotAllocated);
        }
        // The same stepper, so the simulation is taken over as it stands (histories and
        // rest clock included): it goes on exactly as if it had been stepped here.
        let old = std::mem::replace(self, settled);
        // The previous patch's simulation holds the pool's whole capacity: freeing it costs
        // the caller's frame milliseconds, so it is freed on a thread of its own (inline
        // where none can be started).
        if old.sim.is_some() {
            let _ = std::thread::Builder::new()
                .name("granterra-free".into())
                .spawn(move || drop(old));
        }
        Ok(())
    }

    fn wake(&mut self) -> Result<(), GranularError> {
        self.sim_mut()?.wake();
        Ok(())
    }

    fn read_positions(&mut self, out: &mut Vec<[f32; 3]>) -> Result<(), GranularError> {
        let sim = self.sim_mut()?;
        out.clear();
        out.extend(sim.state().particles.xyz());
        Ok(())
    }

    fn read_bodies(&mut self, out: &mut Vec<BodyState>) -> Result<(), GranularError> {
        let sim = self.sim_mut()?;
        let b = &sim.state().bodies;
        out.clear();
        out.extend((0..b.len()).map(|i| BodyState {
            kind: b.kind[i],
            position: b.position[i].to_array(),
            orientation: b.orientation[i].to_array(),
            velocity: b.velocity[i].to_array(),
            angular_velocity: b.omega[i].to_array(),
            frozen: b.frozen[i],
        }));
        Ok(())
    }

    fn stats(&self) -> BackendStats {
        match &self.sim {
            None => BackendStats::default(),
            Some(sim) => BackendStats {
                particles: sim.state().particles.len(),
                bodies: sim.state().bodies.len(),
                substeps_per_frame: sim.substeps_per_frame(),
                kinetic_energy: self.last_ke,
                at_rest: sim.at_rest(),
                bytes: sim.bytes(),
            },
        }
    }
}
