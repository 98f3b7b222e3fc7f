//! The terrain manager: the lifecycle of granular patches leased from a fixed pool of
//! simulations, driven against the [`GranularBackend`] trait.
//!
//! A request leases a pooled backend for a square patch of terrain. Each
//! [`TerrainManager::update`] then does the frame's work for every live patch:
//!
//! ```text
//! Free -> Staging -> Settling -> FadingIn -> Active <-> AtRest -> Reverting -> Free
//!         (upload     (hidden,    (alpha     (stepped)  (drawn,    (granules ->
//!          chunks in   stepped)    0..1,                 not        heightfield)
//!          a budget)               stepped)              stepped)
//! ```
//!
//! - **Staging**: at its first update the leased heightfield region (the patch's samples and
//!   the border band the revert blends) is checked against the other leases and snapshotted,
//!   and the region is converted to granules ([`crate::convert::to_granules`]) — inline, or on
//!   a worker thread over a copy of the heightfield (`ConversionBudget::to_granules_thread`),
//!   taken in at the first update after it finished; the backend is then allocated with the
//!   pool's fixed capacity and chunks are uploaded while the frame's byte budget (shared by
//!   all staging patches, oldest first) lasts.
//! - **Settling**: stepped hidden for `settle_frames` frames, or until the backend is at rest,
//!   and never before the calibration's settling drag is released
//!   ([`crate::granular::material::SettlingDrag::active_frames`], 60 frames by default), in
//!   substeps within the update's [`ConversionBudget`] (at most the frames due; a frame's
//!   rest detection runs with its last substep, so slicing changes nothing in the result).
//! - **FadingIn**: stepped and drawn, alpha `(now - start) / fade_in_s`. A contact wakes the
//!   backend and the patch keeps fading (and stepping).
//! - **Active** -> **AtRest** when the backend reports rest; a contact wakes it back.
//! - After `revert_after_s` without contact a patch at rest turns **Reverting**; from the next
//!   update on its granules (not the objects in it) are read back once and their depth image
//!   is drawn ([`SlicedDepthRender`], in bands of rows within the budget); in the update the
//!   image is whole it is spliced into the heightfield ([`crate::convert::splice_depth`]) and
//!   the backend returns to the pool. The patch is drawn until then. A contact before then
//!   cancels the revert (the image is dropped). A patch still moving when its idle time is up
//!   waits for rest (an `awaiting_rest` event) up to `revert_rest_wait_s` longer: sand
//!   reverted before it has settled stands higher each cycle.
//! - **Abort**: any backend error, a non-finite or runaway kinetic energy, a failed
//!   conversion: the snapshot is written back (the heightfield is bit-identical to the lease)
//!   and the backend returns to the pool.
//!
//! Overlaps: a request whose centre lies inside a live patch is *merged* (served by that
//! patch, counted as a contact); one whose square, grown by `lease_margin_m`, overlaps a live
//! patch's grown square is *refused*. At conversion the leased rectangles are checked again
//! and a patch whose lease would touch another's is aborted. The rules are in [`lease`].
//!
//! Scale: each patch has its own particle scale ([`PatchRequest::particle_scale_m`]); the
//! pool's capacity is sized for the finest, `PoolSettings::particle_scale_m`, and a request
//! that would need more granules than that is refused (`capacity` event).
//!
//! Objects: [`TerrainManager::add_object`] adds a body (an object's particle shell) to a live
//! patch that has settled, [`TerrainManager::read_body`] reads its state back; objects take
//! the particles reserved by `object_reserve_particles` and are left out of the revert.
//!
//! Walls close every patch's simulation at the sides of its grid, outside the frozen ring, so
//! nothing thrown or pushed leaves it.
//!
//! Memory: every lease allocates its backend with the same capacities (from the settings, not
//! from the terrain), so memory does not grow with the number of cycles.
//!
//! Every transition, wake, refusal and merge is a [`ManagerEvent`], collected until
//! [`TerrainManager::events_drain`]; a full pool is an event and an error, never a panic.

mod budget;
mod events;
pub mod lease;
mod objects;
mod report;
mod settings;
mod settle_job;
mod slices;
mod workers;

pub use budget::{ConversionBudget, StepBudget};
pub use events::{EventKind, ManagerEvent, PatchId, PatchState, Reason};
pub use objects::PatchObject;
pub use report::{ConversionCounts, FrameReport, FrameTimings, StateCounts, StepCounts};
pub use settings::{
    ConversionSettings, LeaseSettings, ManagerSettings, PoolSettings, RevertSettings, StepSettings,
};
pub use slices::{DEPTH_BAND_ROWS, SlicedDepthRender};

use lease::{Square, leases_touch};
use settle_job::{DepthInput, DepthJob, PatchSim, SettleJob, SettlePlan, energy_fault, settled};
use slices::{GranulesJob, SliceBudget};

use std::time::Instant;

use glam::Vec3;

use crate::convert::{
    GranulePatch, PatchSpec, SpliceReport, ToGranulesOptions, ToHeightfieldOptions,
    camera_for_patch, splice_depth, splice_sampled, to_granules,
};
use crate::granular::{BodyInit, BodyState, FRAME_DT, GranularBackend, GranularError, UploadChunk};
use crate::heightfield::{Heightfield, Rect};

/// Errors of the terrain manager.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ManagerError {
    /// A setting is NaN, infinite, zero or negative, or otherwise out of range.
    #[error("{field}: {reason}, not {value}")]
    InvalidSetting {
        /// The setting as a scene's `[manager]` table spells it, e.g. `manager.patch_size_m`.
        field: &'static str,
        /// The offending value.
        value: f64,
        /// What is wrong.
        reason: &'static str,
    },
    /// The material (with the rest overrides) is invalid.
    #[error("manager.material: {0}")]
    Material(String),
    /// The pool handed to the manager does not hold `pool_size` backends.
    #[error("manager.pool_size = {expected} but the pool holds {got} backends")]
    PoolSize {
        /// `pool_size`.
        expected: usize,
        /// Backends handed over.
        got: usize,
    },
    /// A request's centre is NaN or infinite.
    #[error("patch centre ({x}, {z}) is not finite")]
    InvalidCenter {
        /// x, metres.
        x: f32,
        /// z, metres.
        z: f32,
    },
    /// Every pooled simulation is leased.
    #[error("all {pool_size} pooled simulations are in use")]
    PoolExhausted {
        /// The pool's size.
        pool_size: usize,
    },
    /// The requested patch overlaps a live patch (squares grown by `lease_margin_m`).
    #[error("the requested patch overlaps live {existing}")]
    Overlap {
        /// The live patch it overlaps.
        existing: PatchId,
    },
    /// No live patch has this id (never leased, or already back in the pool).
    #[error("no live {0}")]
    NoSuchPatch(PatchId),
    /// A request's size or scale is NaN, not positive, or larger than the manager allows.
    #[error("patch request {field} = {value}: {reason}")]
    InvalidRequest {
        /// `size_m` or `particle_scale_m`.
        field: &'static str,
        /// The offending value.
        value: f32,
        /// What is wrong.
        reason: &'static str,
    },
    /// A patch at this scale would hold more granules than a pooled simulation's capacity
    /// (sized for `particle_scale_m`).
    #[error(
        "a patch at particle scale {scale_m} m needs {needed} granules; the pool holds {capacity} (sized for {finest_m} m)"
    )]
    ScaleTooFine {
        /// The scale asked for.
        scale_m: f32,
        /// The finest scale the pool is sized for.
        finest_m: f32,
        /// Granules the patch would need.
        needed: usize,
        /// Granules a pooled simulation holds.
        capacity: usize,
    },
    /// The patch has not settled yet (objects enter once it fades in, is active or rests).
    #[error("{id} is {state:?}: objects enter once it has settled")]
    NotReady {
        /// The patch.
        id: PatchId,
        /// Its state.
        state: PatchState,
    },
    /// The patch's backend refused or failed (the message says why).
    #[error("{id}: {message}")]
    Backend {
        /// The patch.
        id: PatchId,
        /// The backend's error.
        message: String,
    },
}

/// A patch to lease: where, how big, at what particle scale.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PatchRequest {
    /// Centre (x, z), metres.
    pub center_m: [f32; 2],
    /// Side of the square, metres; at most `PoolSettings::patch_size_m`. (default: none,
    /// `patch_size_m`)
    pub size_m: Option<f32>,
    /// Particle scale, metres; not finer than `PoolSettings::particle_scale_m` allows.
    /// (default: none, `particle_scale_m`)
    pub particle_scale_m: Option<f32>,
}

impl PatchRequest {
    /// A request of the default size and scale centred on `center_m`.
    pub fn at(center_m: [f32; 2]) -> Self {
        Self {
            center_m,
            size_m: None,
            particle_scale_m: None,
        }
    }
}

/// What a caller sees of a live patch.
#[derive(Debug, Clone, PartialEq)]
pub struct PatchInfo {
    /// Its id.
    pub id: PatchId,
    /// Its state.
    pub state: PatchState,
    /// Opacity for drawing: 0 while staging and settling, rising over the fade-in, then 1.
    pub alpha: f32,
    /// The patch square.
    pub spec: PatchSpec,
    /// The heightfield samples it covers (known once converted, from its first update).
    pub region: Option<Rect>,
    /// The samples leased and snapshotted (the region and its border band).
    pub leased: Option<Rect>,
    /// Particles uploaded so far.
    pub particles: usize,
    /// The pool slot of its backend.
    pub slot: usize,
    /// Particle positions are `origin_m + particle_scale_m * sim` (once converted).
    pub origin_m: Option<Vec3>,
    /// Particles of granules (live and frozen); object particles follow them.
    pub granule_particles: usize,
    /// The objects added to the patch.
    pub objects: Vec<PatchObject>,
}

/// A live patch.
#[derive(Debug)]
struct Patch {
    id: PatchId,
    slot: usize,
    state: PatchState,
    spec: PatchSpec,
    /// The conversion, from the first update on.
    granules: Option<GranulePatch>,
    /// Leased rectangle and its heights at lease.
    snapshot: Option<(Rect, Vec<f32>)>,
    next_chunk: usize,
    settle_frames: u32,
    fade_start_s: f64,
    /// `now` of the last update (the fade's clock).
    now_s: f64,
    last_contact_s: f64,
    /// A fault found outside `update` (a failed wake), handled at the next update.
    pending_fault: Option<String>,
    /// Objects added.
    objects: Vec<PatchObject>,
    /// `now` of the request.
    requested_s: f64,
    /// Whether the `awaiting_rest` event was logged for the current idle period.
    awaiting_rest: bool,
    /// Heightfield -> granules running on a worker thread.
    granules_job: Option<GranulesJob>,
    /// The whole conversion and settling running on a worker thread.
    settle_job: Option<SettleJob>,
    /// Whether this patch converts and settles on a worker thread (decided at its first
    /// update: `settle_thread` set, the backend able to adopt, the thread started).
    on_thread: Option<bool>,
    /// The revert's depth image, drawn a few bands per update.
    revert_job: Option<SlicedDepthRender>,
    /// The revert's depth image, drawn on a worker thread (with `settle_thread`).
    revert_thread: Option<DepthJob>,
    /// Frames due and not yet stepped under a step budget (drawn patches only).
    owed_frames: u32,
    /// Frames that fell due under a step budget, over the patch's life, and those of them
    /// skipped: the share of its time it lost, which orders the patches to step.
    frames_due: u64,
    frames_skipped: u64,
    /// Substeps of its current frame taken under a step budget (0 between frames).
    taken_in_frame: u32,
    /// The slice that last gave this patch substeps (the tie-break: the one served longest
    /// ago first).
    served_slice: u64,
    /// Wall time of one of its substeps, milliseconds: the slowest recent slice's pace (a
    /// timed step budget sizes the next slice with it).
    ms_per_substep: Option<f64>,
}

/// Longest slice of substeps a timed step budget plans at once, milliseconds.
const STEP_SLICE_MS: f64 = 2.0;

/// What a revert splices: the whole depth image, or the samples a worker took of it.
enum SpliceFrom<'a> {
    Image(&'a crate::convert::DepthImage),
    Samples(&'a crate::convert::SampledDepth),
}

/// The terrain manager: a fixed pool of backends and the patches leased from it.
#[derive(Debug)]
pub struct TerrainManager<B: GranularBackend> {
    settings: ManagerSettings,
    pool: Vec<B>,
    leased: Vec<Option<PatchId>>,
    patches: Vec<Patch>,
    events: Vec<ManagerEvent>,
    next_id: u64,
    accum_s: f64,
    body_capacity: usize,
    particle_capacity: usize,
    scratch: Vec<[f32; 3]>,
    body_scratch: Vec<BodyState>,
    /// Time from the request to the end of settling of the last patch that settled, seconds.
    last_ready_s: Option<f64>,
    /// The heightfield's cell size, metres, from the last update (the leases' reach).
    cell_m: Option<f32>,
    /// Slices of a step budget given (the step budget's clock: a patch whose last slice
    /// came after an update's first was served in that update).
    slices: u64,
}

impl<B: GranularBackend> TerrainManager<B> {
    /// A manager over a pool of backends (exactly `settings.pool.size`; they are allocated
    /// at each lease with the same fixed capacity).
    pub fn new(settings: ManagerSettings, pool: Vec<B>) -> Result<Self, ManagerError> {
        settings.validate()?;
        if pool.len() != settings.pool.size {
            return Err(ManagerError::PoolSize {
                expected: settings.pool.size,
                got: pool.len(),
            });
        }
        let (body_capacity, particle_capacity) = settings.capacity();
        Ok(Self {
            leased: vec![None; pool.len()],
            pool,
            patches: Vec::new(),
            events: Vec::new(),
            next_id: 0,
            accum_s: 0.0,
            body_capacity,
            particle_capacity,
            scratch: Vec::new(),
            body_scratch: Vec::new(),
            last_ready_s: None,
            cell_m: None,
            slices: 0,
            settings,
        })
    }

    /// How long a patch requested now will likely take to take objects in (from the request
    /// to the end of its hidden settling), seconds: the settings' estimate
    /// ([`ManagerSettings::nominal_ready_s`]), or the last patch's measured time where that
    /// was longer (a conversion budget or a slow worker stretches the settle). The world
    /// looks this far ahead for contacts, so that a patch is ready before its object lands.
    pub fn ready_estimate_s(&self) -> f64 {
        let nominal = self.settings.nominal_ready_s();
        self.last_ready_s.map_or(nominal, |m| m.max(nominal))
    }

    /// The margin each square grows by in the overlap check of a request, metres
    /// ([`LeaseSettings::margin_on`] of the heightfield the last update saw): `lease_margin_m`,
    /// but at least `border_ring + 1` cells. Leases that touch are refused at conversion (a
    /// fault), so a request whose lease would is refused here instead.
    pub fn lease_margin_m(&self) -> f32 {
        self.settings.lease.margin_on(self.cell_m)
    }

    /// The settings.
    pub fn settings(&self) -> &ManagerSettings {
        &self.settings
    }

    /// Bodies and particles every pooled simulation is allocated with.
    pub fn capacity(&self) -> (usize, usize) {
        (self.body_capacity, self.particle_capacity)
    }

    /// The pooled backends, leased or not (for statistics).
    pub fn pool(&self) -> &[B] {
        &self.pool
    }

    /// Pooled backends not leased.
    pub fn free_slots(&self) -> usize {
        self.leased.iter().filter(|l| l.is_none()).count()
    }

    /// The backend of a live patch (e.g. to add an object's particles).
    pub fn backend_mut(&mut self, id: PatchId) -> Option<&mut B> {
        let slot = self.patches.iter().find(|p| p.id == id)?.slot;
        Some(&mut self.pool[slot])
    }

    /// The live patches, oldest first.
    pub fn patches(&self) -> Vec<PatchInfo> {
        self.patches
            .iter()
            .map(|p| PatchInfo {
                id: p.id,
                state: p.state,
                alpha: self.alpha(p),
                spec: p.spec,
                region: p.granules.as_ref().map(|g| g.rect),
                leased: p.snapshot.as_ref().map(|s| s.0),
                particles: if p.granules.is_some() {
                    self.pool[p.slot].stats().particles
                } else {
                    0
                },
                slot: p.slot,
                origin_m: p.granules.as_ref().map(|g| g.frame.origin_m),
                granule_particles: p.granules.as_ref().map_or(0, |g| g.particles()),
                objects: p.objects.clone(),
            })
            .collect()
    }

    /// One live patch.
    pub fn patch(&self, id: PatchId) -> Option<PatchInfo> {
        self.patches().into_iter().find(|p| p.id == id)
    }

    /// Takes the events collected since the last call, in order.
    pub fn events_drain(&mut self) -> Vec<ManagerEvent> {
        std::mem::take(&mut self.events)
    }

    fn alpha(&self, p: &Patch) -> f32 {
        match p.state {
            PatchState::Free | PatchState::Staging | PatchState::Settling => 0.0,
            // The fade's clock is the `now` of the last update.
            PatchState::FadingIn => p.fade_alpha(self.settings.conversion.fade_in_s),
            PatchState::Active | PatchState::AtRest | PatchState::Reverting => 1.0,
        }
    }

    fn event(
        &mut self,
        time_s: f64,
        patch: Option<PatchId>,
        kind: EventKind,
        from: Option<PatchState>,
        to: Option<PatchState>,
        reason: Reason,
        detail: Option<String>,
    ) {
        self.events.push(ManagerEvent {
            time_s,
            patch,
            kind,
            from,
            to,
            reason,
            detail,
        });
    }

    fn transition(&mut self, i: usize, to: PatchState, now: f64, reason: Reason) {
        let p = &mut self.patches[i];
        let from = p.state;
        p.state = to;
        let id = p.id;
        self.event(
            now,
            Some(id),
            EventKind::Transition,
            Some(from),
            Some(to),
            reason,
            None,
        );
    }

    /// Asks for a patch of `patch_size_m` centred on world `(x, z)` at time `now` (s).
    ///
    /// A centre inside a live patch is served by it (a contact, `merged` event); a square
    /// that overlaps a live patch's (both grown by `lease_margin_m`) is refused; a full pool is
    /// refused. Refusals are events as well as errors. The region is converted and checked
    /// against the heightfield at the next update (a patch outside it is aborted there).
    pub fn request_patch(
        &mut self,
        center_xz: [f32; 2],
        now: f64,
    ) -> Result<PatchId, ManagerError> {
        self.request(PatchRequest::at(center_xz), now)
    }

    /// [`Self::request_patch`] with a size and particle scale of its own. A scale finer than
    /// the pool's capacity allows is refused (a `capacity` event and
    /// [`ManagerError::ScaleTooFine`]).
    pub fn request(&mut self, req: PatchRequest, now: f64) -> Result<PatchId, ManagerError> {
        let [x, z] = req.center_m;
        let center_xz = req.center_m;
        if !(x.is_finite() && z.is_finite()) {
            return Err(ManagerError::InvalidCenter { x, z });
        }
        let size = req.size_m.unwrap_or(self.settings.pool.patch_size_m);
        let scale = req
            .particle_scale_m
            .unwrap_or(self.settings.pool.particle_scale_m);
        if !(size.is_finite() && size > 0.0 && size <= self.settings.pool.patch_size_m) {
            return Err(ManagerError::InvalidRequest {
                field: "size_m",
                value: size,
                reason: "must be positive and at most manager.patch_size_m",
            });
        }
        if !(scale.is_finite() && scale > 0.0 && 2.0 * scale <= size) {
            return Err(ManagerError::InvalidRequest {
                field: "particle_scale_m",
                value: scale,
                reason: "must be positive and at most half the patch size",
            });
        }
        let granule_capacity = self.body_capacity - self.settings.pool.object_reserve_particles;
        let needed = self.settings.granule_capacity_at(scale, size);
        if needed > granule_capacity {
            self.event(
                now,
                None,
                EventKind::Refused,
                None,
                None,
                Reason::Capacity,
                Some(format!(
                    "request at ({x}, {z}) at scale {scale} m needs {needed} granules; the pool holds {granule_capacity}"
                )),
            );
            return Err(ManagerError::ScaleTooFine {
                scale_m: scale,
                finest_m: self.settings.pool.particle_scale_m,
                needed,
                capacity: granule_capacity,
            });
        }
        let half = 0.5 * size;
        if let Some(p) = self.patches.iter().find(|p| {
            let h = 0.5 * p.spec.size_m;
            (x - p.spec.center_m[0]).abs() <= h && (z - p.spec.center_m[1]).abs() <= h
        }) {
            let id = p.id;
            self.event(
                now,
                Some(id),
                EventKind::Merged,
                None,
                None,
                Reason::Merged,
                Some(format!("request at ({x}, {z})")),
            );
            self.notify_contact(id, now)?;
            return Ok(id);
        }
        let square = Square::new([x, z], 2.0 * half);
        if let Some(p) = self.patches.iter().find(|p| {
            self.settings.lease.squares_conflict(
                square,
                Square::new(p.spec.center_m, p.spec.size_m),
                self.cell_m,
            )
        }) {
            let existing = p.id;
            self.event(
                now,
                Some(existing),
                EventKind::Refused,
                None,
                None,
                Reason::Overlap,
                Some(format!("request at ({x}, {z}) overlaps {existing}")),
            );
            return Err(ManagerError::Overlap { existing });
        }
        let Some(slot) = self.leased.iter().position(|l| l.is_none()) else {
            self.event(
                now,
                None,
                EventKind::Refused,
                None,
                None,
                Reason::PoolExhausted,
                Some(format!(
                    "request at ({x}, {z}): all {} pooled simulations in use",
                    self.pool.len()
                )),
            );
            return Err(ManagerError::PoolExhausted {
                pool_size: self.pool.len(),
            });
        };
        let id = PatchId(self.next_id);
        self.next_id += 1;
        self.leased[slot] = Some(id);
        self.patches.push(Patch {
            id,
            slot,
            state: PatchState::Free,
            spec: PatchSpec {
                center_m: center_xz,
                size_m: size,
                particle_scale_m: scale,
                depth_m: self.settings.pool.depth_at(scale),
            },
            granules: None,
            snapshot: None,
            next_chunk: 0,
            settle_frames: 0,
            fade_start_s: now,
            now_s: now,
            last_contact_s: now,
            pending_fault: None,
            objects: Vec::new(),
            requested_s: now,
            awaiting_rest: false,
            granules_job: None,
            settle_job: None,
            on_thread: None,
            revert_job: None,
            revert_thread: None,
            owed_frames: 0,
            frames_due: 0,
            frames_skipped: 0,
            taken_in_frame: 0,
            served_slice: 0,
            ms_per_substep: None,
        });
        let i = self.patches.len() - 1;
        self.transition(i, PatchState::Staging, now, Reason::Requested);
        Ok(id)
    }

    /// A contact with a patch at time `now` (s): restarts its idle clock and wakes it. A patch
    /// at rest becomes active; one reverting is kept (active again); one fading in keeps
    /// fading and stepping (a `woke` event).
    pub fn notify_contact(&mut self, id: PatchId, now: f64) -> Result<(), ManagerError> {
        let i = self
            .patches
            .iter()
            .position(|p| p.id == id)
            .ok_or(ManagerError::NoSuchPatch(id))?;
        self.patches[i].last_contact_s = now;
        self.patches[i].awaiting_rest = false;
        let state = self.patches[i].state;
        let uploaded = self.patches[i].granules.is_some();
        if !uploaded || state == PatchState::Staging {
            return Ok(());
        }
        let slot = self.patches[i].slot;
        let was_resting = self.pool[slot].stats().at_rest;
        if let Err(e) = self.pool[slot].wake() {
            self.patches[i].pending_fault = Some(format!("wake: {e}"));
            return Ok(());
        }
        match state {
            PatchState::AtRest | PatchState::Reverting => {
                // A revert in progress is dropped: the particles move on.
                self.patches[i].revert_job = None;
                self.patches[i].revert_thread = None;
                self.transition(i, PatchState::Active, now, Reason::Contact);
            }
            PatchState::FadingIn | PatchState::Settling | PatchState::Active if was_resting => {
                self.event(
                    now,
                    Some(id),
                    EventKind::Woke,
                    Some(state),
                    Some(state),
                    Reason::Contact,
                    None,
                );
            }
            _ => {}
        }
        Ok(())
    }

    /// Adds an object's body (an object's particle shell, [`BodyInit::Object`], sim units of
    /// the patch) to a live patch that has settled (fading in, active or at rest) at time
    /// `now`; it counts as a contact and wakes the patch. Refused while staging or settling,
    /// and beyond the backend's capacity (`object_reserve_particles`).
    pub fn add_object(
        &mut self,
        id: PatchId,
        body: BodyInit,
        now: f64,
    ) -> Result<PatchObject, ManagerError> {
        let i = self.index(id)?;
        let state = self.patches[i].state;
        if !matches!(
            state,
            PatchState::FadingIn | PatchState::Active | PatchState::AtRest
        ) {
            return Err(ManagerError::NotReady { id, state });
        }
        let slot = self.patches[i].slot;
        let before = self.pool[slot].stats();
        let particles = match &body {
            BodyInit::Object { offsets, .. } => offsets.len(),
            BodyInit::Granule { .. } => crate::granular::state::GRANULE_PARTICLES,
        };
        self.pool[slot]
            .upload(&UploadChunk { bodies: vec![body] })
            .map_err(|e| ManagerError::Backend {
                id,
                message: format!("adding an object: {e}"),
            })?;
        let object = PatchObject {
            body: before.bodies as u32,
            first_particle: before.particles,
            particles,
        };
        self.patches[i].objects.push(object);
        self.notify_contact(id, now)?;
        Ok(object)
    }

    /// Takes an object's body out of a live patch's simulation (an object leaving the patch):
    /// the backend drops it ([`GranularBackend::remove_body`]) and the objects added after it
    /// move down one body and its particle count ([`PatchObject::object_after_removal`]). Its
    /// granules stay (they revert as usual). A backend that cannot remove bodies refuses
    /// ([`ManagerError::Backend`]) and nothing changes.
    pub fn remove_object(&mut self, id: PatchId, body: u32) -> Result<PatchObject, ManagerError> {
        let i = self.index(id)?;
        let Some(k) = self.patches[i].objects.iter().position(|o| o.body == body) else {
            return Err(ManagerError::Backend {
                id,
                message: format!("body {body} is not an object of the patch"),
            });
        };
        let slot = self.patches[i].slot;
        self.pool[slot]
            .remove_body(body)
            .map_err(|e| ManagerError::Backend {
                id,
                message: format!("removing an object: {e}"),
            })?;
        let gone = self.patches[i].objects.remove(k);
        for o in &mut self.patches[i].objects {
            *o = gone.object_after_removal(*o);
        }
        Ok(gone)
    }

    /// The state of body `body` of a live patch, read back (sim units of the patch).
    pub fn read_body(&mut self, id: PatchId, body: u32) -> Result<BodyState, ManagerError> {
        let i = self.index(id)?;
        let slot = self.patches[i].slot;
        let mut out = std::mem::take(&mut self.body_scratch);
        let r = self.pool[slot]
            .read_bodies(&mut out)
            .map_err(|e| ManagerError::Backend {
                id,
                message: format!("reading bodies: {e}"),
            })
            .and_then(|()| {
                out.get(body as usize)
                    .copied()
                    .ok_or(ManagerError::Backend {
                        id,
                        message: format!("no body {body} (of {})", out.len()),
                    })
            });
        self.body_scratch = out;
        r
    }

    /// The particle positions of a live patch (sim units; granules first, then the objects'
    /// particles), read back into `out` (empty before its conversion).
    pub fn read_positions(
        &mut self,
        id: PatchId,
        out: &mut Vec<[f32; 3]>,
    ) -> Result<(), ManagerError> {
        let i = self.index(id)?;
        out.clear();
        if self.patches[i].granules.is_none() {
            return Ok(());
        }
        let slot = self.patches[i].slot;
        self.pool[slot]
            .read_positions(out)
            .map_err(|e| ManagerError::Backend {
                id,
                message: format!("reading positions: {e}"),
            })
    }

    fn index(&self, id: PatchId) -> Result<usize, ManagerError> {
        self.patches
            .iter()
            .position(|p| p.id == id)
            .ok_or(ManagerError::NoSuchPatch(id))
    }

    /// Does one frame's work at world time `now` (s) after `dt` seconds: reverts the patches
    /// marked earlier (their depth images within the conversion budget, the splice once one
    /// is whole), steps the fading and active patches by the 20 ms frames due and the
    /// settling ones within the conversion budget, converts and uploads staging patches
    /// within the byte budget, and moves patches along their lifecycle. Faults abort the patch and restore its region; they never fail the call.
    pub fn update(&mut self, hf: &mut Heightfield, now: f64, dt: f64) -> FrameReport {
        self.update_in_frame(hf, now, dt, Instant::now())
    }

    /// [`Self::update`] within a frame that began at `frame_start`: a wall-time
    /// [`StepBudget`] counts from there, so the caller's own work earlier in the frame uses
    /// it up first.
    pub fn update_in_frame(
        &mut self,
        hf: &mut Heightfield,
        now: f64,
        dt: f64,
        frame_start: Instant,
    ) -> FrameReport {
        let mut report = FrameReport::default();
        self.cell_m = Some(hf.cell_size());
        // Frames due.
        if dt.is_finite() && dt > 0.0 {
            self.accum_s += dt;
        }
        let due = ((self.accum_s + 1e-9) / f64::from(FRAME_DT))
            .floor()
            .max(0.0) as u64;
        self.accum_s = (self.accum_s - due as f64 * f64::from(FRAME_DT)).max(0.0);
        let max = u64::from(self.settings.step.max_frames_per_update);
        report.frames = due.min(max) as u32;
        report.frames_dropped = due.saturating_sub(max) as u32;

        // Faults found between updates.
        let mut i = 0;
        while i < self.patches.len() {
            if let Some(msg) = self.patches[i].pending_fault.take() {
                self.abort(i, hf, now, msg, &mut report);
            } else {
                i += 1;
            }
        }

        // Reverts marked at an earlier update: the depth image drawn within the budget, the
        // splice in one update once the image is whole (the patch is drawn until then).
        let mut slice = SliceBudget::new(&self.settings.conversion.budget);
        let mut i = 0;
        while i < self.patches.len() {
            if self.patches[i].state == PatchState::Reverting {
                let t = Instant::now();
                let r = self.revert(i, hf, &mut slice, &mut report);
                report.timings.convert_ms += t.elapsed().as_secs_f64() * 1e3;
                match r {
                    Ok(Some(splice)) => {
                        let id = self.patches[i].id;
                        self.transition(i, PatchState::Free, now, Reason::Reverted);
                        self.release(i);
                        report.reverted.push((id, splice));
                    }
                    Ok(None) => i += 1,
                    Err(msg) => self.abort(i, hf, now, msg, &mut report),
                }
            } else {
                i += 1;
            }
        }

        // Stepping: hidden settling in substeps within the budget, the drawn patches in whole
        // frames, or within the step budget.
        let t = Instant::now();
        let budgeted = self.settings.step.budget.is_limited();
        let mut i = 0;
        while i < self.patches.len() {
            let state = self.patches[i].state;
            let steps = matches!(
                state,
                PatchState::Settling | PatchState::FadingIn | PatchState::Active
            );
            if !steps {
                self.patches[i].owed_frames = 0;
                i += 1;
                continue;
            }
            let r = match state {
                PatchState::Settling if report.frames > 0 => {
                    let t_settle = Instant::now();
                    let r = self.settle(i, now, report.frames, &mut slice, &mut report);
                    report.timings.settle_ms += t_settle.elapsed().as_secs_f64() * 1e3;
                    r
                }
                PatchState::Settling => Ok(()),
                // Under a step budget the frames are owed, stepped below.
                _ if budgeted => {
                    self.owe(i, report.frames, &mut report);
                    Ok(())
                }
                _ if report.frames > 0 => self.step(i, now, report.frames, &mut report),
                _ => Ok(()),
            };
            match r {
                Ok(()) => i += 1,
                Err(msg) => self.abort(i, hf, now, msg, &mut report),
            }
        }
        if budgeted {
            self.step_within_budget(hf, now, frame_start, &mut report);
        }
        // Hidden settling is conversion work: it counts in convert_ms, not step_ms.
        report.timings.step_ms =
            (t.elapsed().as_secs_f64() * 1e3 - report.timings.settle_ms).max(0.0);
        report.timings.convert_ms += report.timings.settle_ms;

        // Staging: conversion at the first update, then chunks within the budget.
        let mut budget = self.settings.conversion.upload_budget_bytes_per_frame;
        let mut i = 0;
        while i < self.patches.len() {
            if self.patches[i].state != PatchState::Staging {
                i += 1;
                continue;
            }
            match self.stage(i, hf, now, &mut budget, &mut report) {
                Ok(()) => i += 1,
                Err(msg) => self.abort(i, hf, now, msg, &mut report),
            }
        }

        // Idle patches start reverting, once at rest.
        for i in 0..self.patches.len() {
            let p = &self.patches[i];
            let idle = now - p.last_contact_s;
            if idle < self.settings.revert.after_s {
                continue;
            }
            match p.state {
                PatchState::AtRest => {
                    self.transition(i, PatchState::Reverting, now, Reason::Idle);
                }
                PatchState::Active
                    if idle >= self.settings.revert.after_s + self.settings.revert.rest_wait_s =>
                {
                    self.transition(i, PatchState::Reverting, now, Reason::RestTimeout);
                }
                PatchState::Active if !p.awaiting_rest => {
                    self.patches[i].awaiting_rest = true;
                    let id = self.patches[i].id;
                    self.event(
                        now,
                        Some(id),
                        EventKind::RevertHeld,
                        Some(PatchState::Active),
                        Some(PatchState::Active),
                        Reason::AwaitingRest,
                        Some(format!("idle {idle:.2} s but still moving")),
                    );
                }
                _ => {}
            }
        }

        // Counts.
        for p in &self.patches {
            let n = if p.granules.is_some() {
                self.pool[p.slot].stats().particles
            } else {
                0
            };
            let c = &mut report.counts;
            match p.state {
                PatchState::Free => {}
                PatchState::Staging => c.staging += 1,
                PatchState::Settling => c.settling += 1,
                PatchState::FadingIn => c.fading_in += 1,
                PatchState::Active => c.active += 1,
                PatchState::AtRest => c.at_rest += 1,
                PatchState::Reverting => c.reverting += 1,
            }
            if matches!(
                p.state,
                PatchState::FadingIn
                    | PatchState::Active
                    | PatchState::AtRest
                    | PatchState::Reverting
            ) {
                report.particles_drawn += n;
            }
        }
        // The fade's clock for `patches()`.
        for p in &mut self.patches {
            p.now_s = now;
        }
        report
    }

    /// Steps a patch `frames` frames and moves it along; an error message on a fault.
    fn step(
        &mut self,
        i: usize,
        now: f64,
        frames: u32,
        report: &mut FrameReport,
    ) -> Result<(), String> {
        let slot = self.patches[i].slot;
        let mut at_rest = false;
        for _ in 0..frames {
            let st = self.pool[slot].step_frame().map_err(|e| e.to_string())?;
            report.step.patch_frames += 1;
            report.step.substeps += st.substeps;
            report.step.particle_substeps += st.particles as u64 * u64::from(st.substeps);
            report.step.history_overflow += st.history_overflow;
            report.step.contact_passes = report.step.contact_passes.max(st.passes);
            self.check_energy(i, &st)?;
            at_rest = st.at_rest;
        }
        report.particles_active += self.pool[slot].stats().particles;
        let p = &self.patches[i];
        match p.state {
            PatchState::FadingIn => self.finish_fade(i, now),
            PatchState::Active if at_rest => {
                self.transition(i, PatchState::AtRest, now, Reason::CameToRest);
            }
            _ => {}
        }
        Ok(())
    }

    /// Under a step budget: patch `i` owes the `frames` due, at most `max_lag_frames` (the
    /// rest are skipped and counted).
    fn owe(&mut self, i: usize, frames: u32, report: &mut FrameReport) {
        let lag = self.settings.step.budget.max_lag_frames;
        let p = &mut self.patches[i];
        let owed = p.owed_frames.saturating_add(frames);
        let skipped = owed.saturating_sub(lag);
        report.step.frames_skipped += skipped;
        p.frames_due += u64::from(frames);
        p.frames_skipped += u64::from(skipped);
        p.owed_frames = owed.min(lag);
    }

    /// Steps the drawn patches' owed frames in substeps while the step budget lasts: the
    /// patch furthest behind first (the share of its frames due that it skipped or still owes,
    /// less the part of its current frame taken), the one served longest ago among equals; each owing patch at least one substep. A
    /// frame ends (energy check, rest) with its last substep.
    fn step_within_budget(
        &mut self,
        hf: &mut Heightfield,
        now: f64,
        frame_start: Instant,
        report: &mut FrameReport,
    ) {
        let budget = self.settings.step.budget;
        let mut ps_left = budget.particle_substeps;
        // Slices after this one are this update's.
        let first_slice = self.slices;
        let elapsed_ms = || frame_start.elapsed().as_secs_f64() * 1e3;
        let mut exhausted = false;
        let mut stepped: Vec<PatchId> = Vec::new();
        loop {
            exhausted |= budget.ms.is_some_and(|ms| elapsed_ms() >= ms) || ps_left == Some(0);
            // Once the budget is spent, only the patches not served this update yet (their
            // one substep).
            let pool = &self.pool;
            // The share of its frames due that a patch has not stepped: skipped, owed, less
            // the part of its current frame taken. Skipped frames count, or a patch that
            // lost time earlier would never be owed more than another and never catch up.
            let behind = |p: &Patch| {
                let spf = pool[p.slot].stats().substeps_per_frame.max(1);
                let lost = (p.frames_skipped + u64::from(p.owed_frames)) as f64
                    - f64::from(p.taken_in_frame) / f64::from(spf);
                lost / p.frames_due.max(1) as f64
            };
            let pick = self
                .patches
                .iter()
                .enumerate()
                .filter(|(_, p)| {
                    matches!(p.state, PatchState::FadingIn | PatchState::Active)
                        && p.owed_frames > 0
                        && !(exhausted && p.served_slice > first_slice)
                })
                .map(|(i, p)| (i, behind(p), p.served_slice))
                .max_by(|a, b| a.1.total_cmp(&b.1).then(b.2.cmp(&a.2)))
                .map(|(i, ..)| i);
            let Some(i) = pick else { break };
            let slot = self.patches[i].slot;
            let particles = self.pool[slot].stats().particles.max(1);
            let mut n = u64::MAX;
            if !exhausted {
                if let Some(left) = ps_left {
                    n = n.min(left / particles as u64);
                }
                if let Some(ms) = budget.ms {
                    // Half of what is left, at most STEP_SLICE_MS, at the slowest recent
                    // pace, then the clock is read again: a slice that runs slower than
                    // planned (a core taken, a neighbour-list rebuild) overruns by little.
                    let plan = (0.5 * (ms - elapsed_ms())).clamp(0.0, STEP_SLICE_MS);
                    n = n.min(match self.patches[i].ms_per_substep {
                        Some(per) => (plan / per.max(1e-6)) as u64,
                        None => 1,
                    });
                }
            }
            if exhausted || n == 0 {
                if self.patches[i].served_slice > first_slice {
                    // Too little left for another substep of this one: the budget is spent.
                    exhausted = true;
                    continue;
                }
                n = 1;
            }
            let t = Instant::now();
            let r = self.pool[slot].step_substeps(n.min(u64::from(u32::MAX)) as u32);
            let ms = t.elapsed().as_secs_f64() * 1e3;
            self.slices += 1;
            let p = &mut self.patches[i];
            p.served_slice = self.slices;
            let s = match r {
                Ok(s) => s,
                Err(e) => {
                    self.abort(i, hf, now, e.to_string(), report);
                    continue;
                }
            };
            if s.substeps > 0 {
                // The slowest recent pace: up at once where a slice ran slow, down by a
                // quarter a slice, so that a burst of slow substeps (a neighbour-list
                // rebuild, a core taken) does not overrun the next slices.
                let per = ms / f64::from(s.substeps);
                p.ms_per_substep = Some(p.ms_per_substep.map_or(per, |old| per.max(0.75 * old)));
            }
            p.taken_in_frame += s.substeps;
            report.step.substeps += s.substeps;
            let ps = particles as u64 * u64::from(s.substeps);
            report.step.particle_substeps += ps;
            if let Some(left) = &mut ps_left {
                *left = left.saturating_sub(ps);
            }
            let id = p.id;
            if !stepped.contains(&id) {
                stepped.push(id);
                report.particles_active += self.pool[slot].stats().particles;
            }
            match s.frame {
                Some(st) => {
                    report.step.patch_frames += 1;
                    report.step.history_overflow += st.history_overflow;
                    report.step.contact_passes = report.step.contact_passes.max(st.passes);
                    if let Err(msg) = self.check_energy(i, &st) {
                        self.abort(i, hf, now, msg, report);
                        continue;
                    }
                    let p = &mut self.patches[i];
                    p.owed_frames -= 1;
                    p.taken_in_frame = 0;
                    if st.at_rest {
                        // At rest it steps no more until woken; it owes nothing.
                        p.owed_frames = 0;
                        if p.state == PatchState::Active {
                            self.transition(i, PatchState::AtRest, now, Reason::CameToRest);
                        }
                    }
                }
                // Nothing taken and no frame ended (cannot happen with a frame owed): never
                // spin on it.
                None if s.substeps == 0 => self.patches[i].owed_frames = 0,
                None => {}
            }
        }
        for i in 0..self.patches.len() {
            if self.patches[i].state == PatchState::FadingIn {
                self.finish_fade(i, now);
            }
            let p = &self.patches[i];
            if matches!(p.state, PatchState::FadingIn | PatchState::Active) {
                report.step.frames_owed += p.owed_frames;
            }
        }
    }

    /// A non-finite or runaway kinetic energy in a frame's statistics is a fault.
    fn check_energy(&self, i: usize, st: &crate::granular::FrameStats) -> Result<(), String> {
        energy_fault(st, self.ke_limit(i)).map_or(Ok(()), Err)
    }

    /// Kinetic energy per particle (mass 1) of a particle of patch `i` at `max_speed_m_s`,
    /// sim units: the fault limit.
    fn ke_limit(&self, i: usize) -> f64 {
        let v = f64::from(self.settings.step.max_speed_m_s / self.patches[i].spec.particle_scale_m);
        0.5 * v * v
    }

    /// Steps a settling (hidden) patch in substeps within the update's budget, at most the
    /// `frames` frames due, and moves it to fading in once it has settled.
    fn settle(
        &mut self,
        i: usize,
        now: f64,
        frames: u32,
        slice: &mut SliceBudget,
        report: &mut FrameReport,
    ) -> Result<(), String> {
        let slot = self.patches[i].slot;
        let particles = self.pool[slot].stats().particles;
        let mut frames_left = frames;
        let mut at_rest = false;
        let mut stepped = false;
        while frames_left > 0 {
            let n = slice.settle_allowance(particles, u64::MAX);
            if n == 0 {
                break;
            }
            let t = Instant::now();
            let s = self.pool[slot]
                .step_substeps(n.min(u64::from(u32::MAX)) as u32)
                .map_err(|e| e.to_string())?;
            slice.spend_settle(particles, s.substeps, t);
            report.conversion.settle_substeps += s.substeps;
            report.conversion.settle_particle_substeps += particles as u64 * u64::from(s.substeps);
            stepped |= s.substeps > 0 || s.frame.is_some();
            match s.frame {
                Some(st) => {
                    frames_left -= 1;
                    report.step.patch_frames += 1;
                    report.step.history_overflow += st.history_overflow;
                    report.step.contact_passes = report.step.contact_passes.max(st.passes);
                    self.check_energy(i, &st)?;
                    at_rest = st.at_rest;
                    self.patches[i].settle_frames += 1;
                }
                None if s.substeps == 0 => break,
                None => {}
            }
        }
        if stepped {
            report.particles_active += particles;
        }
        // A bed still under its settling drag is never shown: an object landing on it would
        // meet damped sand.
        let drag_frames = self
            .settings
            .resolved_calibration()
            .settling
            .active_frames();
        if settled(
            self.patches[i].settle_frames,
            at_rest,
            self.settings.conversion.settle_frames,
            drag_frames,
        ) {
            self.start_fade(i, now);
        }
        Ok(())
    }

    /// Settling is over: the patch fades in from `now`.
    fn start_fade(&mut self, i: usize, now: f64) {
        self.last_ready_s = Some(now - self.patches[i].requested_s);
        self.patches[i].fade_start_s = now;
        self.patches[i].now_s = now;
        self.transition(i, PatchState::FadingIn, now, Reason::Settled);
        self.finish_fade(i, now);
    }

    fn finish_fade(&mut self, i: usize, now: f64) {
        let p = &self.patches[i];
        if now - p.fade_start_s >= self.settings.conversion.fade_in_s {
            self.transition(i, PatchState::Active, now, Reason::FadedIn);
        }
    }

    /// Converts (first time) and uploads chunks of a staging patch within `budget`.
    fn stage(
        &mut self,
        i: usize,
        hf: &Heightfield,
        now: f64,
        budget: &mut usize,
        report: &mut FrameReport,
    ) -> Result<(), String> {
        if self.patches[i].on_thread.is_none() {
            let wanted = self.settings.conversion.budget.settle_thread
                && self.pool[self.patches[i].slot].can_adopt();
            self.patches[i].on_thread = Some(wanted);
        }
        if self.patches[i].on_thread == Some(true) {
            let t = Instant::now();
            let r = self.stage_on_thread(i, hf, now, report);
            report.timings.convert_ms += t.elapsed().as_secs_f64() * 1e3;
            if r.is_err() || self.patches[i].on_thread == Some(true) {
                return r;
            }
            // No thread could be started: the patch converts and settles in frames.
        }
        if self.patches[i].granules.is_none() {
            let t = Instant::now();
            let r = self.convert(i, hf, report);
            report.timings.convert_ms += t.elapsed().as_secs_f64() * 1e3;
            if !r? {
                // Still converting on the worker thread.
                return Ok(());
            }
        }
        let t = Instant::now();
        let slot = self.patches[i].slot;
        loop {
            let p = &self.patches[i];
            let g = p.granules.as_ref().expect("converted above");
            let Some(chunk) = g.chunks.get(p.next_chunk) else {
                break;
            };
            let bytes = chunk.bytes();
            if bytes > *budget {
                break;
            }
            let up = chunk.to_upload();
            self.pool[slot]
                .upload(&up)
                .map_err(|e| format!("upload: {e}"))?;
            *budget -= bytes;
            report.conversion.upload_bytes += bytes;
            report.conversion.chunks_uploaded += 1;
            self.patches[i].next_chunk += 1;
        }
        report.timings.upload_ms += t.elapsed().as_secs_f64() * 1e3;
        let p = &self.patches[i];
        let done = p.next_chunk >= p.granules.as_ref().map_or(0, |g| g.chunks.len());
        if done {
            self.patches[i].settle_frames = 0;
            self.transition(i, PatchState::Settling, now, Reason::Uploaded);
        }
        Ok(())
    }

    /// A staging patch converted and settled on a worker thread: at its first update the
    /// lease and the worker's start (where no thread can be started, `on_thread` turns false
    /// and the patch converts and settles in frames instead); then each update gives the worker its frames (waiting in
    /// lock step) and, once it has finished, the pooled backend adopts the settled
    /// simulation and the patch goes through settling to fading in.
    fn stage_on_thread(
        &mut self,
        i: usize,
        hf: &Heightfield,
        now: f64,
        report: &mut FrameReport,
    ) -> Result<(), String> {
        let Some(job) = self.patches[i].settle_job.as_mut() else {
            self.lease(i, hf)?;
            let opts = self.granule_options(i);
            let plan = SettlePlan {
                hf: self.conversion_field(i, hf, &opts)?,
                spec: self.patches[i].spec,
                opts,
                sim: self.patch_sim(),
                settle_frames: self.settings.conversion.settle_frames,
                drag_frames: self
                    .settings
                    .resolved_calibration()
                    .settling
                    .active_frames(),
                ke_limit: self.ke_limit(i),
                free_running: self.settings.conversion.budget.settle_free_running,
                threads: rayon::current_num_threads(),
            };
            match SettleJob::spawn(plan) {
                Some(job) => {
                    self.patches[i].settle_job = Some(job);
                    report.conversion.settle_threads_started += 1;
                }
                None => self.patches[i].on_thread = Some(false),
            }
            return Ok(());
        };
        let waited = job.advance(report.frames);
        report.timings.settle_wait_ms += waited;
        report.timings.settle_ms += waited;
        if !job.is_finished() {
            return Ok(());
        }
        let job = self.patches[i].settle_job.take().ok_or("no settle job")?;
        let mut s = job.take()?;
        self.place(i, hf, &mut s.granules)?;
        let slot = self.patches[i].slot;
        self.pool[slot]
            .adopt(s.backend)
            .map_err(|e| format!("adopt: {e}"))?;
        report.conversion.settle_threads_finished += 1;
        report.conversion.settle_substeps = report
            .conversion
            .settle_substeps
            .saturating_add(s.substeps.min(u64::from(u32::MAX)) as u32);
        report.conversion.settle_particle_substeps += s.particle_substeps;
        let p = &mut self.patches[i];
        p.next_chunk = s.granules.chunks.len();
        p.granules = Some(s.granules);
        p.settle_frames = s.frames;
        self.transition(i, PatchState::Settling, now, Reason::Uploaded);
        self.start_fade(i, now);
        Ok(())
    }

    /// What every pooled simulation is allocated with.
    fn patch_sim(&self) -> PatchSim {
        PatchSim {
            material: self.settings.resolved_material(),
            body_capacity: self.body_capacity,
            particle_capacity: self.particle_capacity,
            grid_height_m: self.settings.pool.grid_height_m,
        }
    }

    /// Heightfield -> granules for a staging patch: at its first update the lease (checked
    /// against the other leases) and its snapshot, then the conversion, inline or on a worker
    /// thread, then the allocation. True once the granules are in.
    fn convert(
        &mut self,
        i: usize,
        hf: &Heightfield,
        report: &mut FrameReport,
    ) -> Result<bool, String> {
        if let Some(job) = &self.patches[i].granules_job {
            if !job.is_finished() {
                return Ok(false);
            }
            let job = self.patches[i].granules_job.take().ok_or("no job")?;
            let g = job.take()?;
            report.conversion.to_granules_finished += 1;
            self.install(i, hf, g)?;
            return Ok(true);
        }
        self.lease(i, hf)?;
        let opts = self.granule_options(i);
        let spec = self.patches[i].spec;
        let field = self.conversion_field(i, hf, &opts)?;
        if self.settings.conversion.budget.to_granules_thread {
            // Where no thread can be started the conversion runs here instead.
            if let Ok(job) = GranulesJob::spawn(field.clone(), spec, opts.clone()) {
                self.patches[i].granules_job = Some(job);
                report.conversion.to_granules_started += 1;
                return Ok(false);
            }
        }
        let g = to_granules(&field, &spec, &opts).map_err(|e| format!("to granules: {e}"))?;
        report.conversion.to_granules_inline += 1;
        self.install(i, hf, g)?;
        Ok(true)
    }

    /// The part of the heightfield patch `i`'s conversion reads, cropped: its samples grown
    /// by the frozen ring's reach and two samples more. Every conversion of a patch (inline,
    /// on the to-granules thread, on the settle thread) reads this crop, so they agree bit
    /// for bit, and a worker copies a patch's neighbourhood, not the terrain.
    fn conversion_field(
        &self,
        i: usize,
        hf: &Heightfield,
        opts: &ToGranulesOptions,
    ) -> Result<Heightfield, String> {
        let spec = &self.patches[i].spec;
        let rect = spec.rect(hf).map_err(|e| format!("to granules: {e}"))?;
        // The ring's columns, a granule's reach and a diameter of slack, in diameters.
        let reach_d = opts.ring_columns as f32 * opts.calibration.column_spacing.max(1.0) + 4.0;
        let cells = (reach_d * spec.particle_scale_m / hf.cell_size()).ceil() as usize + 2;
        hf.crop(rect.grown_within(cells, hf.width(), hf.depth()))
            .map_err(|e| format!("to granules: {e}"))
    }

    /// Names the samples of granules `g` of patch `i`, converted from a crop of `hf`, in
    /// `hf`'s own grid (what the revert overwrites).
    fn place(&self, i: usize, hf: &Heightfield, g: &mut GranulePatch) -> Result<(), String> {
        g.rect = self.patches[i]
            .spec
            .rect(hf)
            .map_err(|e| format!("to granules: {e}"))?;
        Ok(())
    }

    /// The lease of patch `i`: its samples and their border band, refused where they touch
    /// another patch's lease; the snapshot an abort restores. Taken once: a patch that falls
    /// back from its settle thread to frames keeps the lease it has.
    fn lease(&mut self, i: usize, hf: &Heightfield) -> Result<(), String> {
        if self.patches[i].snapshot.is_some() {
            return Ok(());
        }
        let rect = self.patches[i]
            .spec
            .rect(hf)
            .map_err(|e| format!("to granules: {e}"))?;
        let leased = self.settings.lease.leased(rect, hf);
        if let Some(other) = self.patches.iter().find(|p| {
            p.id != self.patches[i].id
                && p.snapshot
                    .as_ref()
                    .is_some_and(|(r, _)| leases_touch(r, &leased))
        }) {
            return Err(format!(
                "the leased region {leased:?} touches {}'s",
                other.id
            ));
        }
        let heights = hf
            .read_region(leased)
            .map_err(|e| format!("snapshot: {e}"))?;
        self.patches[i].snapshot = Some((leased, heights));
        Ok(())
    }

    fn granule_options(&self, i: usize) -> ToGranulesOptions {
        let set = &self.settings;
        ToGranulesOptions {
            seed: set.conversion.seed ^ self.patches[i].id.0.wrapping_mul(0x9e37_79b9_7f4a_7c15),
            chunk_bytes: set
                .conversion
                .chunk_bytes
                .min(set.conversion.upload_budget_bytes_per_frame),
            max_granules: self.body_capacity - set.pool.object_reserve_particles,
            calibration: set.resolved_calibration(),
            ..Default::default()
        }
    }

    /// Allocates patch `i`'s backend (the pool's fixed capacity) for its granules `g`, converted
    /// from a crop of `hf`: their samples are named in `hf`'s own grid.
    fn install(&mut self, i: usize, hf: &Heightfield, mut g: GranulePatch) -> Result<(), String> {
        self.place(i, hf, &mut g)?;
        let config = self
            .patch_sim()
            .config(&g, self.patches[i].spec.particle_scale_m);
        let slot = self.patches[i].slot;
        self.pool[slot]
            .allocate(config)
            .map_err(|e| format!("allocate: {e}"))?;
        self.patches[i].granules = Some(g);
        self.patches[i].next_chunk = 0;
        Ok(())
    }

    /// Granules -> heightfield for a reverting patch: at its first update the read-back and
    /// the camera, then bands of the depth image within the budget; the splice (and
    /// `Some`) once the image is whole.
    fn revert(
        &mut self,
        i: usize,
        hf: &mut Heightfield,
        slice: &mut SliceBudget,
        report: &mut FrameReport,
    ) -> Result<Option<SpliceReport>, String> {
        // With the settle thread the image is drawn on a worker thread started at the first
        // update and taken in at a later one (waited for in lock step).
        if let Some(job) = self.patches[i].revert_thread.take() {
            if !job.is_finished() && self.settings.conversion.budget.settle_free_running {
                self.patches[i].revert_thread = Some(job);
                return Ok(None);
            }
            let t = Instant::now();
            let sampled = job.take()?;
            report.timings.settle_wait_ms += t.elapsed().as_secs_f64() * 1e3;
            report.conversion.revert_rows += self.settings.revert.resolution[1];
            report.conversion.depth_threads_finished += 1;
            return self.splice(i, hf, SpliceFrom::Samples(&sampled));
        }
        if self.patches[i].revert_job.is_none() {
            let slot = self.patches[i].slot;
            let mut pos = std::mem::take(&mut self.scratch);
            let r = self.pool[slot]
                .read_positions(&mut pos)
                .map_err(|e: GranularError| format!("read back: {e}"));
            let job = r.and_then(|()| {
                let p = &self.patches[i];
                let g = p.granules.as_ref().ok_or("reverting before conversion")?;
                // Objects' particles follow the granules'; they leave with their objects.
                pos.truncate(g.particles());
                let world = g.frame.positions_to_world(&pos);
                let radius = g.frame.radius_m();
                let [w, h] = self.settings.revert.resolution;
                let camera = camera_for_patch(hf, &p.spec, &world, radius)
                    .map_err(|e| format!("to heightfield: {e}"))?;
                Ok((world, radius, camera, [w, h]))
            });
            self.scratch = pos;
            let (mut world, radius, camera, size) = job?;
            if self.settings.conversion.budget.settle_thread {
                // The worker reads the terrain under the image from a window of it, so the
                // frame loop only writes the samples it hands back.
                let spec = self.patches[i].spec;
                let to_hf = |e: String| format!("to heightfield: {e}");
                let rect = spec.rect(hf).map_err(|e| to_hf(e.to_string()))?;
                let window = hf
                    .window_over(camera.min_xz, camera.max_xz)
                    .map_err(|e| to_hf(e.to_string()))?;
                let input = DepthInput {
                    positions: world,
                    radius_m: radius,
                    camera,
                    size,
                    spec,
                    rect,
                    window,
                };
                let threads = rayon::current_num_threads();
                match DepthJob::spawn(input, threads) {
                    Ok(t) => {
                        self.patches[i].revert_thread = Some(t);
                        return Ok(None);
                    }
                    // No thread: drawn here in bands.
                    Err(back) => world = back.positions,
                }
            }
            let job = SlicedDepthRender::new(world, radius, camera, size[0], size[1])
                .map_err(|e| format!("to heightfield: {e}"))?;
            self.patches[i].revert_job = Some(job);
        }
        let job = self.patches[i]
            .revert_job
            .as_mut()
            .ok_or("no depth render")?;
        while !job.is_done() {
            let n = slice.band_allowance();
            if n == 0 {
                break;
            }
            let t = Instant::now();
            let rows = job.render_bands(n);
            slice.spend_rows(rows, t);
            report.conversion.revert_rows += rows as u32;
        }
        if !job.is_done() {
            return Ok(None);
        }
        let image = self.patches[i]
            .revert_job
            .take()
            .ok_or("no depth render")?
            .into_image();
        self.splice(i, hf, SpliceFrom::Image(&image))
    }

    /// Splices patch `i`'s revert into the heightfield: its depth image whole, or the samples
    /// its [`DepthJob`] took of it.
    fn splice(
        &self,
        i: usize,
        hf: &mut Heightfield,
        from: SpliceFrom<'_>,
    ) -> Result<Option<SpliceReport>, String> {
        let spec = &self.patches[i].spec;
        let opts = ToHeightfieldOptions {
            resolution: self.settings.revert.resolution,
            border_ring: self.settings.lease.border_ring,
            smoothing: self.settings.revert.smoothing,
        };
        match from {
            SpliceFrom::Image(image) => splice_depth(hf, spec, image, &opts),
            SpliceFrom::Samples(sampled) => splice_sampled(hf, spec, sampled, &opts),
        }
        .map(Some)
        .map_err(|e| format!("to heightfield: {e}"))
    }

    /// Restores the snapshot, logs the fault and returns the backend to the pool.
    fn abort(
        &mut self,
        i: usize,
        hf: &mut Heightfield,
        now: f64,
        msg: String,
        report: &mut FrameReport,
    ) {
        let mut detail = msg;
        if let Some((rect, heights)) = &self.patches[i].snapshot {
            if let Err(e) = hf.write_region(*rect, heights) {
                detail.push_str(&format!("; restoring the snapshot failed: {e}"));
            }
        }
        let p = &mut self.patches[i];
        let from = p.state;
        p.state = PatchState::Free;
        let id = p.id;
        self.event(
            now,
            Some(id),
            EventKind::Transition,
            Some(from),
            Some(PatchState::Free),
            Reason::Fault,
            Some(detail),
        );
        report.aborted.push(id);
        self.release(i);
    }

    /// Returns patch `i`'s backend to the pool and forgets the patch.
    fn release(&mut self, i: usize) {
        let p = self.patches.remove(i);
        self.leased[p.slot] = None;
    }
}

impl Patch {
    fn fade_alpha(&self, fade_in_s: f64) -> f32 {
        if fade_in_s <= 0.0 {
            return 1.0;
        }
        ((self.now_s - self.fade_start_s) / fade_in_s).clamp(0.0, 1.0) as f32
    }
}
