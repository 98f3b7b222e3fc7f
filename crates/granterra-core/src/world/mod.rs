//! The world: a scene's heightfield, its objects and the terrain manager, advanced together
//! one 20 ms frame at a time ([`World::step`]).
//!
//! Each frame:
//!
//! 1. **Spawns** the objects due (every `[[object]]` with its repetitions,
//!    [`crate::scene::Scene::object_spawns`]); each mesh is loaded once, its mass and inertia
//!    come from its volume and density ([`crate::mesh::mass_properties`]).
//! 2. **Objects off any patch** move as rigid bodies colliding with the heightfield
//!    ([`rigid`]: damped penalty and Coulomb friction at the mesh's vertices, substeps inside
//!    the 20 ms), and come to rest on it.
//! 3. **Contact prediction**: an object in the air (or moving along the ground) whose lowest
//!    point meets the heightfield on its ballistic path within the time a patch takes to be
//!    ready ([`crate::manager::TerrainManager::ready_estimate_s`]) plus `lookahead_s` asks
//!    for a patch
//!    centred on the predicted contact point, at the particle scale of the camera's distance
//!    to it (`[manager] scale_bands`, or fixed by `[manager] particle_scale_m`). A full pool
//!    or a scale too fine for the pool's capacity is an event (`object_on_heightfield`) and
//!    the object keeps colliding with the heightfield; a request that overlaps a live patch
//!    is served by that patch when the object lies inside it. An object asks once: while it
//!    moves over or towards its pending patch it waits for it (asking again every frame
//!    would merge into the same patch every frame); it lets the patch go when it comes to
//!    rest outside it or moves away with its centre outside it (then asking again, while it
//!    moves, after `retry_after_s`). An object that asked (or
//!    travelled) and comes to rest on the heightfield asks for a patch centred on it (kept on
//!    the heightfield) once no live patch comes within the lease gap of that square
//!    (`object_waits_for_patch`, once per blocking patch), or waits for a live patch it lies
//!    inside; where no square on the heightfield holds it, it stays there
//!    (`object_on_heightfield`, `outside`).
//! 4. **Entering**: once its patch has settled (fading in, active or at rest) and the object
//!    lies inside the patch (its footprint, the contact points at its orientation, grown by
//!    a particle) and below the top of its grid, the object becomes its particle shell in the
//!    patch's simulation ([`crate::mesh::ShellCache`] at the patch's scale,
//!    [`crate::granular::BodyInit::Object`]; position in sim units, moved up (or down, at
//!    most a particle) until its shell's particles just touch the granules under it, pair by
//!    pair, so it sits on the bed's surface (`lift_m` in the event; half a particle up where
//!    no granule lies under it; an object falling faster than `contact_speed_m_s` is only
//!    moved up, out of the granules, and falls onto them itself); velocity divided by the
//!    scale by the backend). A resting
//!    object whose shell set on the bed would reach above the grid gives up
//!    (`object_on_heightfield`, `grid_height`). Its mass and inertia in sim units take one particle's mass as the mass of a
//!    sphere of the particle diameter at [`WorldOptions::grain_density_kg_m3`].
//! 5. The **manager** updates (stages, settles, fades in, steps, rests, reverts). Each
//!    revert's splice is a `patch_spliced` event with the sand volume over the samples it
//!    touched before and after (`volume_before_m3`, `volume_after_m3`).
//! 6. **On a patch** the object's pose follows its body (read back every frame), and while it
//!    moves it is a contact of the patch (`notify_contact`), which keeps the patch from
//!    reverting. When the patch reverts (its granules, not the object, become heightfield) or
//!    aborts, the object leaves with its final pose and settles onto the new heightfield,
//!    dent included.
//! 7. **Travelling**: an object on a patch whose footprint comes within
//!    [`WorldOptions::travel_margin_m`] of a side of the patch's square while it moves
//!    outwards (faster than `contact_speed_m_s`) leaves the patch with its pose and velocity
//!    (m/s): its body is taken out of the running simulation
//!    ([`TerrainManager::remove_object`], [`GranularBackend::remove_body`]); the granules,
//!    and the track they hold, stay and revert later as usual. It goes on as a rigid body on
//!    the heightfield and asks for the next patch ahead of it, beyond the side it crossed:
//!    the new square clear of the old one by twice `lease_margin_m` and by the two leases'
//!    border rings ([`crate::manager::lease`], the rules the manager refuses by, so it
//!    neither refuses it nor aborts it for a touching lease),
//!    moved on so it holds where the object's path on the heightfield stops
//!    ([`predict_path`] over [`WorldOptions::travel_horizon_s`]; no patch ahead where it
//!    stops short of the nearest one, it asks once at rest), across the middle of its path
//!    inside the square, kept on the heightfield. It enters that patch when
//!    it is ready and the object lies inside it. Events: `object_left_patch` (`why`:
//!    `travelling`, the `side`, `velocity_m_s`, `particles_removed`), `object_patch_requested`
//!    (`travelling_from`, `ahead_of`), `object_entered_patch` (`travelled_from`). A refusal
//!    (full pool, overlap, capacity) is the usual `object_on_heightfield` and the object
//!    stays a rigid body (asking again after `retry_after_s` while it moves); a patch ahead
//!    that would leave the heightfield ends the travel. Both backends remove bodies (the GPU
//!    one through a read-back, `GpuDemSim::remove_body`); a backend that cannot (the trait's
//!    default) keeps the object in its patch, where it meets the walls at the grid's sides as
//!    before (one `object_stays_in_patch` event).
//!
//! [`WorldOptions::shrink`] runs a scene at a fraction of its particle count (the way to run
//! the paper's scenes on the CPU): every patch's particle scale grows by `shrink^(-1/3)`, so a
//! patch holds about `shrink` times the particles.

mod build;
pub mod rigid;

use std::path::PathBuf;
use std::sync::Arc;
use std::time::Instant;

use glam::{Mat3, Mat4, Quat, Vec3};

use crate::granular::{BodyInit, FRAME_DT, GranularBackend};
use crate::heightfield::{Heightfield, Rect};
use crate::manager::lease::Square;
use crate::manager::{
    FrameReport, ManagerError, ManagerSettings, PatchId, PatchRequest, PatchState, TerrainManager,
};
use crate::mesh::{MeshError, ShellCache, ShellOptions, TriMesh};
use crate::metrics::Event;
use crate::scene::{ObjectSpawn, SceneError, TriggerSpec};

pub use rigid::{
    PredictedContact, PredictedPath, RigidBody, RigidParams, RigidShape, predict_contact,
    predict_path,
};

/// Errors of building a world.
#[derive(Debug, thiserror::Error)]
pub enum WorldError {
    /// The scene's terrain could not be built (or another scene error).
    #[error(transparent)]
    Scene(#[from] SceneError),
    /// An object's mesh could not be loaded, or has no volume, or its shell failed.
    #[error("object[{object}].mesh {}: {source}", path.display())]
    Mesh {
        /// Index of the `[[object]]` table.
        object: usize,
        /// The mesh file.
        path: PathBuf,
        /// What went wrong.
        source: MeshError,
    },
    /// The manager refused its settings or the pool.
    #[error("manager: {0}")]
    Manager(#[from] ManagerError),
    /// An option of [`WorldOptions`] is out of range.
    #[error("world option {field} = {value}: {reason}")]
    InvalidOption {
        /// The option.
        field: &'static str,
        /// Its value.
        value: f64,
        /// What is wrong.
        reason: &'static str,
    },
    /// The pool at its capacity needs more memory than the machine has.
    #[error(
        "{field}: at a particle scale of {scale_m} m a pooled simulation holds {particles} particles; the pool of {pool_size} needs at least {need_gib:.1} GiB, more than this machine's {have_gib:.1} GiB (a coarser scale, a smaller manager.patch_size_m or pool_size, or --shrink)"
    )]
    PoolMemory {
        /// The field that sets the finest scale.
        field: String,
        /// The finest particle scale (shrink applied), metres.
        scale_m: f32,
        /// Particles a pooled simulation is allocated for.
        particles: usize,
        /// Pooled simulations.
        pool_size: usize,
        /// Memory the pool needs at capacity at least (the CPU stepper's state), GiB.
        need_gib: f64,
        /// The machine's physical memory, GiB.
        have_gib: f64,
    },
    /// A `[[patch]]` the manager cannot hold.
    #[error("patch[{index}].{field}: {reason}")]
    Patch {
        /// Index of the `[[patch]]` table.
        index: usize,
        /// The field.
        field: &'static str,
        /// What is wrong.
        reason: String,
    },
}

/// How a world runs a scene (plain fields, defaults given).
#[derive(Debug, Clone, PartialEq)]
pub struct WorldOptions {
    /// Fraction of the scene's particle count to run, `0 < shrink <= 1`: every patch's
    /// particle scale grows by `shrink^(-1/3)`, so each patch holds about `shrink` times the
    /// particles (1.0 = full size; e.g. 0.01 runs the paper scenes on the CPU). (default: 1.0)
    pub shrink: f32,
    /// Density of the grain material, kg/m^3: one particle of diameter `s` weighs
    /// `grain_density * pi/6 * s^3`, which sets an object's mass in sim units. (default: 2650,
    /// quartz)
    pub grain_density_kg_m3: f32,
    /// Objects a patch holds at once: the particles reserved per pooled simulation are this
    /// many of the largest shell at the finest scale. (default: 2)
    pub objects_per_patch: usize,
    /// The rigid-body contact with the heightfield.
    pub rigid: RigidParams,
    /// Manager settings used instead of the scene's (`scene.manager.settings`, e.g. to
    /// shorten the settle or coarsen the revert's depth image); the world still decides on
    /// top of them (`world::build::manager_settings`): `pool.particle_scale_m` (the finest
    /// scale in use), `material` (the scene's), the settle threads' pace and the wall-time
    /// step budget (by `realtime`) and `pool.object_reserve_particles` (at least the
    /// objects' shells). (default: none)
    pub manager: Option<ManagerSettings>,
    /// Speed of an object on a patch above which it counts as a contact of the patch, m/s.
    /// (default: 0.05)
    pub contact_speed_m_s: f32,
    /// Seconds between repeated patch requests for an object still moving after a refusal.
    /// (default: 1.0)
    pub retry_after_s: f32,
    /// An object on a patch whose footprint (its bounding radius around the centre of mass)
    /// comes within this distance of a side of the patch's square while it moves outwards
    /// faster than `contact_speed_m_s` leaves the patch and travels on, metres. (default: 0.25)
    pub travel_margin_m: f32,
    /// How far ahead a travelling object's path on the heightfield is predicted (stepped as
    /// a rigid body until it rests) to place the next patch where it stops, seconds.
    /// (default: 3.0)
    pub travel_horizon_s: f32,
    /// The frames are paced to wall time (`granterra run --realtime`): the manager's settle
    /// threads then settle on wall time instead of keeping step with the simulated frames
    /// (`ConversionBudget::settle_free_running`). (default: false)
    pub realtime: bool,
}

impl Default for WorldOptions {
    fn default() -> Self {
        Self {
            shrink: 1.0,
            grain_density_kg_m3: 2650.0,
            objects_per_patch: 2,
            rigid: RigidParams::default(),
            manager: None,
            contact_speed_m_s: 0.05,
            retry_after_s: 1.0,
            travel_margin_m: 0.25,
            travel_horizon_s: 3.0,
            realtime: false,
        }
    }
}

impl WorldOptions {
    /// The factor every particle scale is multiplied by: `shrink^(-1/3)`.
    pub fn scale_factor(&self) -> f32 {
        self.shrink.powf(-1.0 / 3.0)
    }

    fn validate(&self) -> Result<(), WorldError> {
        let bad = |field, value: f32, reason| {
            Err(WorldError::InvalidOption {
                field,
                value: f64::from(value),
                reason,
            })
        };
        if !(self.shrink.is_finite() && self.shrink > 0.0 && self.shrink <= 1.0) {
            return bad("shrink", self.shrink, "must be in (0, 1]");
        }
        if !(self.grain_density_kg_m3.is_finite() && self.grain_density_kg_m3 > 0.0) {
            return bad(
                "grain_density_kg_m3",
                self.grain_density_kg_m3,
                "must be positive and finite",
            );
        }
        if self.objects_per_patch == 0 {
            return bad("objects_per_patch", 0.0, "must be at least 1");
        }
        let r = &self.rigid;
        for (field, v) in [
            ("rigid.stiffness_hz", r.stiffness_hz),
            ("rigid.damping_ratio", r.damping_ratio),
            ("rigid.rest_speed_m_s", r.rest_speed_m_s),
            ("rigid.rest_time_s", r.rest_time_s),
        ] {
            if !(v.is_finite() && v > 0.0) {
                return bad(field, v, "must be positive and finite");
            }
        }
        if !(r.friction.is_finite() && r.friction >= 0.0) {
            return bad("rigid.friction", r.friction, "must be finite, not negative");
        }
        if r.substeps == 0 {
            return bad("rigid.substeps", 0.0, "must be at least 1");
        }
        if !r.gravity_m_s2.is_finite() {
            return bad("rigid.gravity_m_s2", f32::NAN, "must be finite");
        }
        for (field, v) in [
            ("contact_speed_m_s", self.contact_speed_m_s),
            ("retry_after_s", self.retry_after_s),
            ("travel_margin_m", self.travel_margin_m),
            ("travel_horizon_s", self.travel_horizon_s),
        ] {
            if !(v.is_finite() && v >= 0.0) {
                return bad(field, v, "must be finite, not negative");
            }
        }
        Ok(())
    }
}

/// What one [`World::step`] did.
#[derive(Debug, Clone, Default)]
pub struct WorldFrame {
    /// Frame number (1 for the first step).
    pub frame: u64,
    /// World time at the end of the frame, seconds.
    pub time_s: f64,
    /// The frame's events: the manager's (`patch_*`) and the objects' (`object_*`).
    pub events: Vec<Event>,
    /// The manager's report of its update.
    pub report: FrameReport,
    /// Wall time of spawning, moving, predicting and handing over objects (shell builds
    /// excluded), milliseconds.
    pub objects_ms: f64,
    /// Wall time of the manager's update, milliseconds (its conversions and uploads included).
    pub manager_ms: f64,
    /// Wall time of the conversions: the manager's (to granules and back) and the shells
    /// built for entering objects, milliseconds.
    pub convert_ms: f64,
    /// Wall time of the uploads, milliseconds.
    pub upload_ms: f64,
    /// Wall time of the patch stepping, milliseconds.
    pub step_ms: f64,
    /// Bytes of granules uploaded this frame.
    pub upload_bytes: usize,
    /// Particles of the patches stepped.
    pub particles_active: usize,
    /// Particles of the patches drawn.
    pub particles_drawn: usize,
    /// Objects in the world.
    pub objects: usize,
    /// Objects on a patch.
    pub objects_on_patches: usize,
    /// Travelling objects' paths predicted this frame ([`predict_path`], the dearest part
    /// of `objects_ms`).
    pub paths_predicted: u32,
}

/// An object as the renderer sees it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ObjectView {
    /// Index into [`World::meshes`].
    pub mesh: usize,
    /// Mesh to world, metres.
    pub transform: Mat4,
    /// The patch it is in, if any.
    pub on_patch: Option<PatchId>,
    /// Whether it rests.
    pub at_rest: bool,
}

/// A live patch as the renderer sees it.
#[derive(Debug, Clone, PartialEq)]
pub struct PatchView {
    /// Its id.
    pub id: PatchId,
    /// Its state.
    pub state: PatchState,
    /// Opacity (0 while staging and settling, rising over the fade-in, then 1).
    pub alpha: f32,
    /// World position of the sim origin: `world = origin_m + particle_scale_m * sim`.
    pub origin_m: Vec3,
    /// Particle diameter, metres.
    pub particle_scale_m: f32,
    /// Lower corner (x, z) of the patch square, metres.
    pub rect_min_m: [f32; 2],
    /// Upper corner (x, z) of the patch square, metres.
    pub rect_max_m: [f32; 2],
    /// Particle positions, sim units: granules (live and frozen) first, then objects'.
    pub positions: Vec<[f32; 3]>,
    /// Body index of each particle.
    pub body_ids: Vec<u32>,
    /// Particles of objects (the last ones of `positions`).
    pub object_particles: usize,
}

/// A mesh with its mass properties at one density.
#[derive(Debug)]
struct Model {
    mesh: usize,
    density_kg_m3: f32,
    shape: Arc<RigidShape>,
    /// The shape with at most [`PATH_POINTS`] contact points, for [`predict_path`].
    path_shape: RigidShape,
    /// Whether the mass came from the closed mesh.
    volume_m3: f32,
}

#[derive(Debug, Clone, Copy, PartialEq)]
enum Phase {
    /// Moving or resting on the heightfield.
    OffPatch,
    /// A particle shell in a patch's simulation.
    OnPatch {
        patch: PatchId,
        body: u32,
        scale_m: f32,
        origin_m: Vec3,
    },
}

#[derive(Debug, Clone, Copy, PartialEq)]
enum Request {
    /// No patch asked for.
    None,
    /// Waiting for this patch to settle.
    Pending(PatchId),
    /// Refused at this time (retry after `retry_after_s` while still moving).
    Refused(f64),
    /// A travelling object's path was seen at this time to stop short of the nearest patch
    /// it may have ahead: predicted again after `retry_after_s` while it moves (a path is
    /// [`predict_path`]'s `travel_horizon_s` of rigid steps, too dear for every frame); at
    /// rest it asks for a patch centred on it at once.
    NoneAhead(f64),
}

/// A side of a patch's square an object left through.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Side {
    /// 0: x, 1: z.
    axis: usize,
    /// -1: the lower side, +1: the upper side.
    sign: f32,
}

impl Side {
    fn name(self) -> &'static str {
        match (self.axis, self.sign > 0.0) {
            (0, false) => "-x",
            (0, true) => "+x",
            (_, false) => "-z",
            (_, true) => "+z",
        }
    }
}

/// An object that left a patch through a side, on its way to the next.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Travel {
    /// The patch it left (its lease is kept clear of).
    from: PatchId,
    /// The side it left through.
    side: Side,
}

#[derive(Debug)]
struct Object {
    /// Running number of the object (spawn order).
    id: u64,
    model: usize,
    body: RigidBody,
    phase: Phase,
    request: Request,
    /// Set after leaving a patch that reverted or aborted: it asks for no new patch.
    settled_out: bool,
    /// Set after leaving a patch through a side: the next patch is asked for ahead of it.
    travel: Option<Travel>,
    /// Set when its patch's backend could not let it leave (it stays and meets the walls).
    stays: bool,
    /// Set once it asks for a patch (or leaves one through a side) until it enters one: an
    /// object that wants sand and comes to rest on the heightfield asks for a patch centred
    /// on it.
    seeking: bool,
    /// The live patch an object at rest waits for to go (its event is sent once per patch).
    blocked_by: Option<PatchId>,
}

/// Most contact points of the shape a travelling object's path is predicted with
/// ([`predict_path`]: `travel_horizon_s` of rigid steps of a copy, in one frame). A shape's
/// own reach 1,024; this coarser copy of it makes a 3 s path about 8 times cheaper and moves
/// where it stops by little (the contact force is shared among the points touching).
const PATH_POINTS: usize = 128;

/// Gap left between an entering object's shell and the granules under it, particle
/// diameters.
const ENTRY_CLEARANCE: f32 = 0.02;

/// Horizontal (x, z) components of a vector.
fn xz(v: Vec3) -> [f32; 2] {
    [v.x, v.z]
}

/// A spawn's orientation from its `rotation_deg`: about the world x, then y, then z axis.
fn spawn_orientation(rotation_deg: [f32; 3]) -> Quat {
    let [x, y, z] = rotation_deg.map(f32::to_radians);
    (Quat::from_rotation_z(z) * Quat::from_rotation_y(y) * Quat::from_rotation_x(x)).normalize()
}

/// The horizontal footprint of a body at its orientation, relative to its centre of mass:
/// the least and greatest x and z of its contact points, `[x_lo, z_lo, x_hi, z_hi]`.
fn footprint(orientation: Quat, shape: &RigidShape) -> [f32; 4] {
    let mut f = [
        f32::INFINITY,
        f32::INFINITY,
        f32::NEG_INFINITY,
        f32::NEG_INFINITY,
    ];
    for p in &shape.points {
        let w = orientation * *p;
        f = [f[0].min(w.x), f[1].min(w.z), f[2].max(w.x), f[3].max(w.z)];
    }
    if f[0] > f[2] {
        // No points: the bounding radius.
        let r = shape.radius_m;
        return [-r, -r, r, r];
    }
    f
}

/// The world: heightfield, objects and terrain manager of a scene (see the module
/// documentation).
pub struct World<B: GranularBackend> {
    manager: TerrainManager<B>,
    hf: Heightfield,
    /// How the world triggers patches (the scene's `[manager]`).
    trigger: TriggerSpec,
    options: WorldOptions,
    meshes: Vec<TriMesh>,
    models: Vec<Model>,
    /// Model of each `[[object]]`.
    object_model: Vec<usize>,
    spawns: Vec<ObjectSpawn>,
    next_spawn: usize,
    objects: Vec<Object>,
    next_object: u64,
    shells: ShellCache,
    /// `[[patch]]`s not yet requested.
    hand_patches: Vec<build::HandPatch>,
    time_s: f64,
    frame: u64,
    events: Vec<Event>,
    shell_ms: f64,
    /// Paths predicted in the frame being stepped.
    paths_predicted: u32,
    /// Particle positions read back (reused).
    scratch: Vec<[f32; 3]>,
}

impl<B: GranularBackend> std::fmt::Debug for World<B> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("World")
            .field("time_s", &self.time_s)
            .field("objects", &self.objects.len())
            .field("patches", &self.manager.patches().len())
            .finish()
    }
}

/// Whether the square of half-side `half` (metres) about `center` (x, z) lies on `hf`.
fn square_on_heightfield(hf: &Heightfield, center: [f32; 2], half: f32) -> bool {
    let (o, e) = (hf.origin(), hf.extent());
    (0..2).all(|k| center[k] - half >= o[k] && center[k] + half <= o[k] + e[k])
}

impl<B: GranularBackend> World<B> {
    /// The authoritative heightfield (its dirty rectangles feed the clipmap).
    pub fn heightfield(&self) -> &Heightfield {
        &self.hf
    }

    /// Takes the heightfield's dirty rectangles (for the clipmap's update).
    pub fn take_dirty(&mut self) -> Vec<Rect> {
        self.hf.take_dirty()
    }

    /// World time, seconds.
    pub fn time_s(&self) -> f64 {
        self.time_s
    }

    /// The terrain manager.
    pub fn manager(&self) -> &TerrainManager<B> {
        &self.manager
    }

    /// The options.
    pub fn options(&self) -> &WorldOptions {
        &self.options
    }

    /// Each object's mesh (metres, the object's scale applied), loaded once.
    pub fn meshes(&self) -> &[TriMesh] {
        &self.meshes
    }

    /// The rigid shape (mass, inertia, contact points) of `[[object]]` table `object`.
    pub fn object_shape(&self, object: usize) -> Option<&RigidShape> {
        self.object_model
            .get(object)
            .map(|&m| &*self.models[m].shape)
    }

    /// Volume of the solid of `[[object]]` table `object`, cubic metres.
    pub fn object_volume_m3(&self, object: usize) -> Option<f32> {
        self.object_model
            .get(object)
            .map(|&m| self.models[m].volume_m3)
    }

    /// The particle scale a triggered patch centred at `point` gets with the camera at `eye`
    /// (the scene's bands or fixed scale, times the shrink factor).
    pub fn scale_for(&self, eye: Vec3, point: Vec3) -> f32 {
        let d = eye.distance(point);
        let s = self.trigger.scale_for_distance(d) * self.options.scale_factor();
        s.max(self.manager.settings().pool.particle_scale_m)
    }

    /// The objects spawned so far.
    pub fn objects(&self) -> Vec<ObjectView> {
        self.objects
            .iter()
            .map(|o| {
                let model = &self.models[o.model];
                let com = model.shape.center_of_mass_m;
                ObjectView {
                    mesh: model.mesh,
                    transform: Mat4::from_rotation_translation(o.body.orientation, o.body.position)
                        * Mat4::from_translation(-com),
                    on_patch: match o.phase {
                        Phase::OnPatch { patch, .. } => Some(patch),
                        Phase::OffPatch => None,
                    },
                    at_rest: o.body.at_rest,
                }
            })
            .collect()
    }

    /// Centre of mass of each object spawned so far, metres.
    pub fn object_positions(&self) -> Vec<Vec3> {
        self.objects.iter().map(|o| o.body.position).collect()
    }

    /// The live patches with their particles read back (see [`PatchView`]).
    pub fn patch_views(&mut self) -> Vec<PatchView> {
        let mut out = Vec::new();
        for info in self.manager.patches() {
            let Some(origin_m) = info.origin_m else {
                continue;
            };
            let mut positions = Vec::new();
            if self
                .manager
                .read_positions(info.id, &mut positions)
                .is_err()
            {
                continue;
            }
            let g = info.granule_particles.min(positions.len());
            let mut body_ids: Vec<u32> = (0..g)
                .map(|i| (i / crate::granular::state::GRANULE_PARTICLES) as u32)
                .collect();
            let mut object_particles = 0;
            for o in &info.objects {
                body_ids.extend(std::iter::repeat_n(o.body, o.particles));
                object_particles += o.particles;
            }
            body_ids.resize(positions.len(), u32::MAX);
            out.push(PatchView {
                id: info.id,
                state: info.state,
                alpha: info.alpha,
                origin_m,
                particle_scale_m: info.spec.particle_scale_m,
                rect_min_m: info.spec.min_m(),
                rect_max_m: info.spec.max_m(),
                positions,
                body_ids,
                object_particles,
            });
        }
        out
    }

    /// Object `o` is refused a patch at `now` because none would lie on the heightfield: it
    /// stays on the heightfield, and the `object_on_heightfield` event says why.
    fn refuse_outside(&mut self, o: usize, now: f64, detail: &str) {
        self.objects[o].request = Request::Refused(now);
        let e = self
            .object_event(o, "object_on_heightfield")
            .with("reason", "outside")
            .with("detail", detail);
        self.events.push(e);
    }

    fn object_event(&mut self, o: usize, kind: &str) -> Event {
        let ob = &self.objects[o];
        let patch = match ob.phase {
            Phase::OnPatch { patch, .. } => Some(patch.0),
            Phase::OffPatch => match ob.request {
                Request::Pending(p) => Some(p.0),
                _ => None,
            },
        };
        let p = ob.body.position;
        Event::new(self.time_s, patch, kind)
            .with("object", ob.id)
            .with("position_m", [p.x, p.y, p.z])
    }

    /// Advances one 20 ms frame with the camera at `camera_eye` (see the module
    /// documentation).
    pub fn step(&mut self, camera_eye: Vec3) -> WorldFrame {
        let dt = FRAME_DT;
        self.frame += 1;
        self.time_s = self.frame as f64 * f64::from(dt);
        let now = self.time_s;
        self.shell_ms = 0.0;
        self.paths_predicted = 0;
        let t_objects = Instant::now();

        // Hand-placed patches, at the first frame.
        for (index, center, size, scale) in std::mem::take(&mut self.hand_patches) {
            let scale = scale.unwrap_or_else(|| {
                let h = self.hf.sample_bilinear(center[0], center[1]);
                self.scale_for(camera_eye, Vec3::new(center[0], h, center[1]))
            });
            let req = PatchRequest {
                center_m: center,
                size_m: Some(size),
                particle_scale_m: Some(scale),
            };
            if let Err(e) = self.manager.request(req, now) {
                self.events.push(
                    Event::new(now, None, "patch_placement_refused")
                        .with("patch_index", index)
                        .with("detail", e.to_string()),
                );
            }
        }

        // Spawns.
        while let Some(sp) = self.spawns.get(self.next_spawn).copied() {
            if f64::from(sp.time_s) > now + 1e-9 {
                break;
            }
            self.next_spawn += 1;
            let model = self.object_model[sp.object];
            let shape = Arc::clone(&self.models[model].shape);
            let q = spawn_orientation(sp.rotation_deg);
            let com = Vec3::from(sp.position) + q * shape.center_of_mass_m;
            let body = RigidBody::new(&shape, com, q, Vec3::from(sp.velocity), Vec3::ZERO);
            self.objects.push(Object {
                id: self.next_object,
                model,
                body,
                phase: Phase::OffPatch,
                request: Request::None,
                settled_out: false,
                travel: None,
                stays: false,
                seeking: false,
                blocked_by: None,
            });
            self.next_object += 1;
            let i = self.objects.len() - 1;
            let e = self
                .object_event(i, "object_spawned")
                .with("table", sp.object)
                .with("repetition", sp.repetition);
            self.events.push(e);
        }

        // Off-patch objects: rigid bodies on the heightfield, prediction, entering.
        for i in 0..self.objects.len() {
            if self.objects[i].phase != Phase::OffPatch {
                continue;
            }
            let shape = Arc::clone(&self.models[self.objects[i].model].shape);
            let was_resting = self.objects[i].body.at_rest;
            self.objects[i]
                .body
                .step(&shape, &self.hf, &self.options.rigid, dt);
            if self.objects[i].body.at_rest && !was_resting {
                let e = self
                    .object_event(i, "object_at_rest")
                    .with("on", "heightfield");
                self.events.push(e);
            }
            self.predict_and_request(i, &shape, camera_eye, now);
            self.try_enter(i, &shape, now);
        }
        let mut objects_ms = t_objects.elapsed().as_secs_f64() * 1e3 - self.shell_ms;

        // The manager.
        let t_manager = Instant::now();
        // A step budget counts from the frame's start: the objects' work above uses it first.
        let report = self
            .manager
            .update_in_frame(&mut self.hf, now, f64::from(dt), t_objects);
        let manager_ms = t_manager.elapsed().as_secs_f64() * 1e3;
        let mut events: Vec<Event> = self
            .manager
            .events_drain()
            .iter()
            .map(|e| e.to_metrics_event())
            .collect();
        // Each splice's sand volume over the samples it touched, before and after.
        for (id, splice) in &report.reverted {
            events.push(
                Event::new(now, Some(id.0), "patch_spliced")
                    .with("volume_before_m3", splice.volume_before_m3)
                    .with("volume_after_m3", splice.volume_after_m3)
                    .with("covered_fraction", splice.covered_fraction)
                    .with("samples", splice.blended.w * splice.blended.h),
            );
        }

        // On-patch objects: follow the body, count contacts, leave on revert or abort.
        let t_after = Instant::now();
        let gone: Vec<(PatchId, &'static str)> = report
            .reverted
            .iter()
            .map(|(id, _)| (*id, "reverted"))
            .chain(report.aborted.iter().map(|id| (*id, "aborted")))
            .collect();
        for i in 0..self.objects.len() {
            match self.objects[i].phase {
                Phase::OnPatch { patch, .. } => {
                    if let Some((_, why)) = gone.iter().find(|(id, _)| *id == patch) {
                        self.leave(i, why);
                    } else {
                        self.follow(i, now);
                    }
                }
                Phase::OffPatch => {
                    if let Request::Pending(p) = self.objects[i].request {
                        if self.manager.patch(p).is_none() {
                            // Reverted or aborted before the object entered: asked again
                            // after `retry_after_s` if it still moves.
                            self.objects[i].request = Request::Refused(now);
                        }
                    }
                }
            }
        }
        objects_ms += t_after.elapsed().as_secs_f64() * 1e3;

        let mut world_events = std::mem::take(&mut self.events);
        world_events.append(&mut events);
        let objects_on_patches = self
            .objects
            .iter()
            .filter(|o| matches!(o.phase, Phase::OnPatch { .. }))
            .count();
        WorldFrame {
            frame: self.frame,
            time_s: now,
            events: world_events,
            objects_ms,
            manager_ms,
            convert_ms: report.timings.convert_ms + self.shell_ms,
            upload_ms: report.timings.upload_ms,
            step_ms: report.timings.step_ms,
            upload_bytes: report.conversion.upload_bytes,
            particles_active: report.particles_active,
            particles_drawn: report.particles_drawn,
            objects: self.objects.len(),
            objects_on_patches,
            paths_predicted: self.paths_predicted,
            report,
        }
    }

    /// Contact prediction for an off-patch object and the patch request it makes.
    fn predict_and_request(&mut self, i: usize, shape: &RigidShape, eye: Vec3, now: f64) {
        let o = &self.objects[i];
        let speed = o.body.velocity(shape).length();
        let moving = !o.body.at_rest && (!o.body.in_contact || speed > 0.3);
        if o.settled_out {
            // Out of its patch, it settles on the heightfield it left (nothing else moves
            // it): no new patch, or it would lease one for its own settling.
            return;
        }
        let at_rest = o.body.at_rest;
        if at_rest {
            // It stopped on the heightfield (between patches, beside one, or refused one):
            // if it wanted sand it asks for a patch centred on it below.
            self.objects[i].travel = None;
            if !self.objects[i].seeking {
                return;
            }
        } else if !moving && o.travel.is_none() {
            return;
        }
        let o = &self.objects[i];
        match o.request {
            Request::Pending(_) => return,
            Request::Refused(at) if now - at < f64::from(self.options.retry_after_s) => return,
            Request::NoneAhead(at)
                if !at_rest && now - at < f64::from(self.options.retry_after_s) =>
            {
                return;
            }
            _ => {}
        }
        if at_rest {
            self.request_at_rest(i, shape, eye, now);
            return;
        }
        if let Some(t) = o.travel {
            self.request_ahead(i, t, shape, eye, now);
            return;
        }
        // Far enough ahead that the patch is ready `lookahead_s` before the object lands.
        let horizon = f64::from(self.trigger.lookahead_s) + self.manager.ready_estimate_s();
        let Some(c) = predict_contact(
            &o.body,
            shape,
            &self.hf,
            self.options.rigid.gravity_m_s2,
            horizon as f32,
            FRAME_DT,
        ) else {
            return;
        };
        let scale = self.scale_for(eye, c.point_m);
        let orientation = o.body.orientation;
        // A patch must lie on the heightfield.
        let half = 0.5 * self.manager.settings().pool.patch_size_m;
        if !square_on_heightfield(&self.hf, [c.center_m.x, c.center_m.z], half) {
            self.objects[i].request = Request::Refused(now);
            let e = self
                .object_event(i, "object_on_heightfield")
                .with("reason", "outside")
                .with("detail", "a patch there would not lie on the heightfield");
            self.events.push(e);
            return;
        }
        // Centred under the object's centre at the contact (its lowest point may be any
        // corner of a flat bottom).
        let req = PatchRequest {
            center_m: [c.center_m.x, c.center_m.z],
            size_m: None,
            particle_scale_m: Some(scale),
        };
        self.objects[i].seeking = true;
        let e = self
            .object_event(i, "object_contact_predicted")
            .with("in_s", c.in_s)
            .with("contact_m", [c.point_m.x, c.point_m.y, c.point_m.z])
            .with("particle_scale_m", scale);
        self.events.push(e);
        match self.manager.request(req, now) {
            Ok(id) => {
                self.objects[i].request = Request::Pending(id);
                let e = self
                    .object_event(i, "object_patch_requested")
                    .with("particle_scale_m", scale);
                self.events.push(e);
            }
            Err(ManagerError::Overlap { existing })
                if self.inside(existing, c.center_m, orientation, shape) =>
            {
                // Served by the live patch it lands in.
                let _ = self.manager.notify_contact(existing, now);
                self.objects[i].request = Request::Pending(existing);
                let e = self
                    .object_event(i, "object_patch_requested")
                    .with("served_by", existing.0);
                self.events.push(e);
            }
            Err(err) => self.refused(i, &err, now),
        }
    }

    /// The next patch of a travelling object: ahead of it along the side it left through,
    /// its square the lease gap ([`crate::manager::LeaseSettings::placement_gap_m`]) clear of
    /// the patch it left, as near as that allows (the object just inside its near side where the
    /// patch it left is gone); across, where its velocity takes it by then.
    fn request_ahead(&mut self, i: usize, t: Travel, shape: &RigidShape, eye: Vec3, now: f64) {
        let settings = self.manager.settings();
        let half = 0.5 * settings.pool.patch_size_m;
        let gap = settings.lease.placement_gap_m(self.hf.cell_size());
        let body = &self.objects[i].body;
        let p = xz(body.position);
        let v = xz(body.velocity(shape));
        let (a, b, sg) = (t.side.axis, 1 - t.side.axis, t.side.sign);
        let f = footprint(body.orientation, shape);
        // Its extent towards the side it travels to.
        let back = if sg > 0.0 { -f[a] } else { f[a + 2] };
        // The scale is that of the patch where the object is now (refined below).
        let h = self.hf.sample_bilinear(p[0], p[1]);
        let s0 = self.scale_for(eye, Vec3::new(p[0], h, p[1]));
        // Nearest: the object just inside the near side.
        let mut ca = p[a] + sg * (half - back - s0 - 1e-3);
        if let Some(old) = self.manager.patch(t.from) {
            // The two squares the lease gap apart.
            let clear = old.spec.center_m[a] + sg * (0.5 * old.spec.size_m + half + gap);
            ca = if sg > 0.0 {
                ca.max(clear)
            } else {
                ca.min(clear)
            };
        }
        // Where it goes on the heightfield (its friction there), until it rests or for
        // `travel_horizon_s`: `u` ahead of it along the side's axis, `w` across.
        self.paths_predicted += 1;
        let path_shape = &self.models[self.objects[i].model].path_shape;
        let path = predict_path(
            body,
            path_shape,
            &self.hf,
            &self.options.rigid,
            self.options.travel_horizon_s,
            FRAME_DT,
        );
        let u = |q: Vec3| (xz(q)[a] - p[a]) * sg;
        // Its extent ahead (the far side of its footprint).
        let fwd = if sg > 0.0 { f[a + 2] } else { -f[a] };
        let mut uc = (ca - p[a]) * sg;
        // The span of `u` its centre may have inside a square centred at `uc`.
        let span = |uc: f32| (uc - half + back + s0, uc + half - fwd - s0);
        if path.stops {
            let us = path.points_m.last().map_or(0.0, |q| u(*q));
            if us < span(uc).0 {
                // It stops short of the nearest square it can have: no patch ahead; once at
                // rest it asks for one centred on it (when the patch it left has gone).
                self.objects[i].request = Request::NoneAhead(now);
                return;
            }
            // The square holds where it stops (moved on from the nearest if need be).
            uc = uc.max(us + fwd + s0 + 1e-3 - half);
        }
        let ca = p[a] + sg * uc;
        let (lo, hi) = span(uc);
        let (mut w_lo, mut w_hi) = (f32::INFINITY, f32::NEG_INFINITY);
        for q in &path.points_m {
            if (lo..=hi).contains(&u(*q)) {
                w_lo = w_lo.min(xz(*q)[b]);
                w_hi = w_hi.max(xz(*q)[b]);
            }
        }
        let [ox, oz] = self.hf.origin();
        let [ex, ez] = self.hf.extent();
        let mut c = [0.0f32; 2];
        c[a] = ca;
        // Across: the middle of its path inside the square (or where its velocity takes it
        // by the time it gets there), kept on the heightfield where it can be.
        let (o_b, e_b) = if b == 0 { (ox, ex) } else { (oz, ez) };
        c[b] = if w_lo <= w_hi {
            0.5 * (w_lo + w_hi)
        } else {
            let towards = v[a] * sg;
            let t_arrive = if towards > 1e-3 {
                (uc / towards).min(self.trigger.lookahead_s.max(0.0))
            } else {
                0.0
            };
            p[b] + (v[b] * t_arrive).clamp(-0.5 * half, 0.5 * half)
        };
        if e_b >= 2.0 * half {
            c[b] = c[b].clamp(o_b + half, o_b + e_b - half);
        }
        let hc = self.hf.sample_bilinear(c[0], c[1]);
        let scale = self.scale_for(eye, Vec3::new(c[0], hc, c[1]));
        if !square_on_heightfield(&self.hf, c, half) {
            // No patch ahead: it goes on (and comes to rest) on the heightfield.
            self.objects[i].travel = None;
            self.refuse_outside(
                i,
                now,
                "a patch ahead of it would not lie on the heightfield",
            );
            return;
        }
        if let Some(e) = self.request_patch(i, c, scale, now) {
            let e = e
                .with("ahead_of", t.side.name())
                .with("travelling_from", t.from.0);
            self.events.push(e);
        }
    }

    /// An object that wanted sand and rests on the heightfield: served by a live patch it lies
    /// inside, else it asks for a patch centred on it (kept on the heightfield) once no live
    /// patch comes within the lease gap of that square
    /// ([`crate::manager::LeaseSettings::placement_gap_m`]) (it waits for them to revert or be
    /// released; an `object_waits_for_patch` event, once per patch), as often as refusals
    /// allow (`retry_after_s`).
    fn request_at_rest(&mut self, i: usize, shape: &RigidShape, eye: Vec3, now: f64) {
        let settings = self.manager.settings();
        let half = 0.5 * settings.pool.patch_size_m;
        let gap = settings.lease.placement_gap_m(self.hf.cell_size());
        let body = &self.objects[i].body;
        let (p, q) = (body.position, body.orientation);
        let patches = self.manager.patches();
        if let Some(info) = patches
            .iter()
            .find(|info| self.inside(info.id, p, q, shape))
        {
            // It lies inside a live patch: it enters once that has settled.
            self.objects[i].request = Request::Pending(info.id);
            self.objects[i].blocked_by = None;
            let e = self
                .object_event(i, "object_patch_requested")
                .with("served_by", info.id.0)
                .with("at_rest", true);
            self.events.push(e);
            return;
        }
        let [ox, oz] = self.hf.origin();
        let [ex, ez] = self.hf.extent();
        if ex < 2.0 * half || ez < 2.0 * half {
            self.objects[i].request = Request::Refused(now);
            self.objects[i].seeking = false;
            let e = self
                .object_event(i, "object_on_heightfield")
                .with("reason", "outside")
                .with("detail", "the heightfield is smaller than a patch");
            self.events.push(e);
            return;
        }
        let c = [
            p.x.clamp(ox + half, ox + ex - half),
            p.z.clamp(oz + half, oz + ez - half),
        ];
        // The square kept on the heightfield must still hold it (its footprint and a
        // particle), or it could never enter: it stays on the heightfield.
        let f = footprint(q, shape);
        let s = self.scale_for(eye, p);
        let holds = p.x + f[0] - s >= c[0] - half
            && p.x + f[2] + s <= c[0] + half
            && p.z + f[1] - s >= c[1] - half
            && p.z + f[3] + s <= c[1] + half;
        if !holds {
            self.objects[i].seeking = false;
            self.refuse_outside(
                i,
                now,
                "a patch holding it would not lie on the heightfield",
            );
            return;
        }
        let square = Square::new(c, 2.0 * half);
        let blocker = patches.iter().find(|info| {
            square.closer_than(Square::new(info.spec.center_m, info.spec.size_m), gap)
        });
        if let Some(info) = blocker {
            if self.objects[i].blocked_by != Some(info.id) {
                self.objects[i].blocked_by = Some(info.id);
                let e = self
                    .object_event(i, "object_waits_for_patch")
                    .with("blocked_by", info.id.0)
                    .with("center_m", c);
                self.events.push(e);
            }
            return;
        }
        self.objects[i].blocked_by = None;
        let scale = self.scale_for(eye, p);
        if let Some(e) = self.request_patch(i, c, scale, now) {
            self.events.push(e.with("at_rest", true));
        }
    }

    /// Asks for a patch centred at `center_m` at `scale` for object `i`. Granted, the object
    /// waits for it and the `object_patch_requested` event (scale and centre) is returned for
    /// the caller to complete and push; refused, [`Self::refused`] logs it and gives `None`.
    fn request_patch(
        &mut self,
        i: usize,
        center_m: [f32; 2],
        scale: f32,
        now: f64,
    ) -> Option<Event> {
        let req = PatchRequest {
            center_m,
            size_m: None,
            particle_scale_m: Some(scale),
        };
        match self.manager.request(req, now) {
            Ok(id) => {
                self.objects[i].request = Request::Pending(id);
                Some(
                    self.object_event(i, "object_patch_requested")
                        .with("particle_scale_m", scale)
                        .with("center_m", center_m),
                )
            }
            Err(err) => {
                self.refused(i, &err, now);
                None
            }
        }
    }

    /// A refused request: the object stays a rigid body on the heightfield and asks again
    /// after `retry_after_s` if it still moves.
    fn refused(&mut self, i: usize, err: &ManagerError, now: f64) {
        self.objects[i].request = Request::Refused(now);
        let reason = match err {
            ManagerError::PoolExhausted { .. } => "pool_exhausted",
            ManagerError::Overlap { .. } => "overlap",
            ManagerError::ScaleTooFine { .. } => "capacity",
            _ => "refused",
        };
        let e = self
            .object_event(i, "object_on_heightfield")
            .with("reason", reason)
            .with("detail", err.to_string());
        self.events.push(e);
    }

    /// Whether an object with its centre of mass at `p` and its orientation lies inside a
    /// live patch's square: its footprint, grown by one particle of the patch.
    fn inside(&self, id: PatchId, p: Vec3, orientation: Quat, shape: &RigidShape) -> bool {
        let Some(info) = self.manager.patch(id) else {
            return false;
        };
        let s = info.spec.particle_scale_m;
        let f = footprint(orientation, shape);
        let [x0, z0] = info.spec.min_m();
        let [x1, z1] = info.spec.max_m();
        p.x + f[0] - s >= x0 && p.x + f[2] + s <= x1 && p.z + f[1] - s >= z0 && p.z + f[3] + s <= z1
    }

    /// Hands an off-patch object into its patch once the patch has settled.
    fn try_enter(&mut self, i: usize, shape: &RigidShape, now: f64) {
        let Request::Pending(id) = self.objects[i].request else {
            return;
        };
        let Some(info) = self.manager.patch(id) else {
            self.objects[i].request = Request::None;
            return;
        };
        if !matches!(
            info.state,
            PatchState::FadingIn | PatchState::Active | PatchState::AtRest
        ) {
            return;
        }
        let Some(origin_m) = info.origin_m else {
            return;
        };
        let body = &self.objects[i].body;
        if !self.inside(id, body.position, body.orientation, shape) {
            // Not (or no longer, or not yet) inside the square: it waits while it moves
            // towards it or over it; at rest, or moving away with its centre outside, it lets
            // the patch go. Moving, it asks again (elsewhere) only after `retry_after_s`: a
            // request that lands in the same patch would be merged into it and let go again
            // every frame.
            let [x0, z0] = info.spec.min_m();
            let [x1, z1] = info.spec.max_m();
            let p = body.position;
            let c = info.spec.center_m;
            let outside = p.x < x0 || p.x > x1 || p.z < z0 || p.z > z1;
            let v = body.velocity(shape);
            let away = (p.x - c[0]) * v.x + (p.z - c[1]) * v.z > 0.0;
            if body.at_rest {
                self.objects[i].request = Request::None;
            } else if outside && away {
                self.objects[i].request = Request::Refused(now);
            }
            return;
        }
        let s = info.spec.particle_scale_m;
        let settings = self.manager.settings();
        // The grid starts one particle below the sim origin (the lowest bedrock).
        let grid_top = origin_m.y + settings.pool.grid_height_m - s;
        if body.top_y(shape) + 0.5 * s > grid_top {
            return;
        }
        let model = &self.models[self.objects[i].model];
        let t = Instant::now();
        let shell = self.shells.get_or_build(
            &self.meshes[model.mesh],
            &ShellOptions::new(s, model.density_kg_m3),
        );
        self.shell_ms += t.elapsed().as_secs_f64() * 1e3;
        let shell = match shell {
            Ok(sh) => sh,
            Err(e) => {
                self.objects[i].request = Request::Refused(now);
                let ev = self
                    .object_event(i, "object_on_heightfield")
                    .with("reason", "shell")
                    .with("detail", e.to_string());
                self.events.push(ev);
                return;
            }
        };
        // Set on the bed's surface: moved up (or down, at most a particle) until its shell's
        // particles just touch the granules' (a freshly settled bed may stand above or below
        // the heightfield it came from, and a coarse shell's particles reach below the mesh);
        // half a particle up where no granule lies under it. A falling object is only moved
        // up, out of the granules: it comes down onto them itself, without a jump.
        let body = &self.objects[i].body;
        let falling = body.velocity(shape).y < -self.options.contact_speed_m_s;
        let (p, q, top_y) = (body.position, body.orientation, body.top_y(shape));
        let shell_w: Vec<Vec3> = shell
            .offsets_m
            .iter()
            .map(|o| p + q * Vec3::from(*o))
            .collect();
        let (mut lo, mut hi) = (Vec3::splat(f32::INFINITY), Vec3::splat(f32::NEG_INFINITY));
        for w in &shell_w {
            lo = lo.min(*w);
            hi = hi.max(*w);
        }
        let mut lift = if falling { 0.0 } else { 0.5 * s };
        let mut pos = std::mem::take(&mut self.scratch);
        if lo.is_finite() && self.manager.read_positions(id, &mut pos).is_ok() {
            let (a, b) = (lo - Vec3::splat(s), hi + Vec3::splat(s));
            let mut need = f32::NEG_INFINITY;
            for g in &pos[..info.granule_particles.min(pos.len())] {
                let g = origin_m + s * Vec3::from(*g);
                if g.x < a.x || g.x > b.x || g.z < a.z || g.z > b.z {
                    continue;
                }
                for w in &shell_w {
                    let d2 = (w.x - g.x).powi(2) + (w.z - g.z).powi(2);
                    if d2 < s * s {
                        // Centres one diameter apart: the two spheres touch.
                        need = need.max(g.y + (s * s - d2).sqrt() - w.y);
                    }
                }
            }
            if need.is_finite() {
                let least = if falling { 0.0 } else { -s };
                lift = (need + ENTRY_CLEARANCE * s).max(least);
            }
        }
        self.scratch = pos;
        if top_y + lift > grid_top {
            if self.objects[i].body.at_rest {
                // Resting, it will not come lower: it stays on the heightfield (a patch over
                // a terrain this high above its lowest point cannot hold it).
                self.objects[i].request = Request::Refused(now);
                self.objects[i].seeking = false;
                let e = self
                    .object_event(i, "object_on_heightfield")
                    .with("reason", "grid_height")
                    .with(
                        "detail",
                        format!(
                            "its top set on the bed ({:.3} m) is above patch {}'s grid ({grid_top:.3} m)",
                            top_y + lift,
                            id.0
                        ),
                    );
                self.events.push(e);
            }
            return;
        }
        // Sim units: lengths / s, masses / one particle's mass.
        let m_particle = self.options.grain_density_kg_m3 * std::f32::consts::PI / 6.0 * s * s * s;
        let mass = shell.mass_kg / m_particle;
        let inertia =
            Mat3::from_cols_array_2d(&shell.inertia_kg_m2).transpose() / (m_particle * s * s);
        // The shell's offsets are about its own centre of mass, the same point as the rigid
        // shape's (both from the mesh's volume).
        let offsets: Vec<Vec3> = shell.offsets_m.iter().map(|o| Vec3::from(*o) / s).collect();
        let body = &self.objects[i].body;
        let position = (body.position + Vec3::new(0.0, lift, 0.0) - origin_m) / s;
        let init = BodyInit::Object {
            offsets,
            mass,
            inertia,
            position,
            orientation: body.orientation,
            velocity_m_s: body.velocity(shape),
            angular_velocity: body.angular_velocity(shape),
        };
        match self.manager.add_object(id, init, now) {
            Ok(po) => {
                self.objects[i].phase = Phase::OnPatch {
                    patch: id,
                    body: po.body,
                    scale_m: s,
                    origin_m,
                };
                self.objects[i].body.wake();
                self.objects[i].seeking = false;
                self.objects[i].blocked_by = None;
                let travelled = self.objects[i].travel.take();
                let mut e = self
                    .object_event(i, "object_entered_patch")
                    .with("particles", po.particles)
                    .with("particle_scale_m", s)
                    .with("mass_sim", mass)
                    .with("lift_m", lift);
                if let Some(t) = travelled {
                    e = e.with("travelled_from", t.from.0);
                }
                self.events.push(e);
            }
            Err(err) => {
                self.objects[i].request = Request::Refused(now);
                let e = self
                    .object_event(i, "object_on_heightfield")
                    .with("reason", "capacity")
                    .with("detail", err.to_string());
                self.events.push(e);
            }
        }
    }

    /// An on-patch object's pose follows its body; while it moves it is a contact.
    fn follow(&mut self, i: usize, now: f64) {
        let Phase::OnPatch {
            patch,
            body,
            scale_m,
            origin_m,
        } = self.objects[i].phase
        else {
            return;
        };
        let st = match self.manager.read_body(patch, body) {
            Ok(st) => st,
            Err(_) => return,
        };
        let shape = Arc::clone(&self.models[self.objects[i].model].shape);
        let v = Vec3::from(st.velocity) * scale_m;
        let w = Vec3::from(st.angular_velocity);
        let q = Quat::from_array(st.orientation).normalize();
        let position = origin_m + Vec3::from(st.position) * scale_m;
        if !(position.is_finite() && v.is_finite() && q.is_finite()) {
            return;
        }
        let moving = v.length() > self.options.contact_speed_m_s
            || w.length() * shape.radius_m > self.options.contact_speed_m_s;
        if !self.objects[i].stays {
            if let Some(side) = self.exit_side(patch, position, q, v, &shape) {
                let pose = (position, q, v, w);
                if self.depart(i, patch, body, side, pose, &shape) {
                    return;
                }
            }
        }
        let o = &mut self.objects[i];
        o.body = RigidBody::new(&shape, position, q, v, w);
        let patch_resting = self
            .manager
            .patch(patch)
            .is_some_and(|p| p.state == PatchState::AtRest);
        o.body.at_rest = patch_resting || !moving;
        if moving {
            let _ = self.manager.notify_contact(patch, now);
        }
    }

    /// The side of its patch's square an on-patch object at `p` (orientation `q`) moving at
    /// `v` leaves through: its footprint within `travel_margin_m` of the side, moving
    /// outwards faster than `contact_speed_m_s` (the nearest such side).
    fn exit_side(
        &self,
        patch: PatchId,
        p: Vec3,
        q: Quat,
        v: Vec3,
        shape: &RigidShape,
    ) -> Option<Side> {
        let info = self.manager.patch(patch)?;
        let [x0, z0] = info.spec.min_m();
        let [x1, z1] = info.spec.max_m();
        let f = footprint(q, shape);
        let m = self.options.travel_margin_m;
        let vmin = self.options.contact_speed_m_s;
        [
            (p.x + f[0] - x0, -v.x, 0, -1.0),
            (x1 - p.x - f[2], v.x, 0, 1.0),
            (p.z + f[1] - z0, -v.z, 1, -1.0),
            (z1 - p.z - f[3], v.z, 1, 1.0),
        ]
        .into_iter()
        .filter(|&(gap, out, _, _)| gap < m && out > vmin)
        .min_by(|a, b| a.0.total_cmp(&b.0))
        .map(|(_, _, axis, sign)| Side { axis, sign })
    }

    /// An on-patch object leaves its patch through `side` with its pose and velocity (m/s),
    /// its body taken out of the patch's simulation (the granules, and the track they hold,
    /// stay); it goes on as a rigid body on the heightfield (lifted out of it where the
    /// heightfield lies above a point of it) and asks for the next patch ahead of it. Returns
    /// false (and the object stays, once and for all) where the backend cannot remove it.
    fn depart(
        &mut self,
        i: usize,
        patch: PatchId,
        body: u32,
        side: Side,
        (position, q, v, w): (Vec3, Quat, Vec3, Vec3),
        shape: &RigidShape,
    ) -> bool {
        let gone = match self.manager.remove_object(patch, body) {
            Ok(gone) => gone,
            Err(err) => {
                self.objects[i].stays = true;
                let e = self
                    .object_event(i, "object_stays_in_patch")
                    .with("reason", "backend")
                    .with("side", side.name())
                    .with("detail", err.to_string());
                self.events.push(e);
                return false;
            }
        };
        // The objects added after it moved down one body.
        for o in &mut self.objects {
            if let Phase::OnPatch {
                patch: p, body: b, ..
            } = &mut o.phase
            {
                if *p == patch {
                    *b = gone.body_after_removal(*b);
                }
            }
        }
        let mut rb = RigidBody::new(shape, position, q, v, w);
        let lift = rb.penetration(shape, &self.hf);
        rb.position.y += lift;
        let e = self
            .object_event(i, "object_left_patch")
            .with("why", "travelling")
            .with("side", side.name())
            .with("velocity_m_s", [v.x, v.y, v.z])
            .with("particles_removed", gone.particles)
            .with("lift_m", lift);
        let o = &mut self.objects[i];
        o.body = rb;
        o.phase = Phase::OffPatch;
        o.request = Request::None;
        o.travel = Some(Travel { from: patch, side });
        o.seeking = true;
        self.events.push(e);
        true
    }

    /// An object leaves its patch (reverted or aborted) with its last pose and no velocity,
    /// set on the new heightfield (lifted out of it where the revert's surface lies above a
    /// point of it), and settles there as a rigid body; it asks for no new patch.
    fn leave(&mut self, i: usize, _why: &str) {
        let shape = Arc::clone(&self.models[self.objects[i].model].shape);
        let o = &mut self.objects[i];
        o.body = RigidBody::new(
            &shape,
            o.body.position,
            o.body.orientation,
            Vec3::ZERO,
            Vec3::ZERO,
        );
        let lift = o.body.penetration(&shape, &self.hf);
        o.body.position.y += lift;
        let why = _why;
        let e = self.object_event(i, "object_left_patch").with("why", why);
        let o = &mut self.objects[i];
        o.phase = Phase::OffPatch;
        o.request = Request::None;
        o.settled_out = true;
        o.travel = None;
        o.seeking = false;
        self.events.push(e);
    }
}
