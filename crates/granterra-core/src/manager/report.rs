//! What one [`super::TerrainManager::update`] did: [`FrameReport`], grouped into the
//! patches' states and particles, the wall-time timings, the conversion counters and the
//! stepping counters.

use crate::convert::SpliceReport;

use super::PatchId;

/// What one [`super::TerrainManager::update`] did.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct FrameReport {
    /// 20 ms frames due this update (the accumulated `dt`, at most `max_frames_per_update`).
    pub frames: u32,
    /// Frames due beyond `max_frames_per_update`, dropped.
    pub frames_dropped: u32,
    /// Patches in each state at the end of the update.
    pub counts: StateCounts,
    /// Particles of the patches stepped this update.
    pub particles_active: usize,
    /// Particles of the patches drawn (fading in, active, at rest, reverting).
    pub particles_drawn: usize,
    /// Patches converted back into the heightfield, with what the splice changed.
    pub reverted: Vec<(PatchId, SpliceReport)>,
    /// Patches aborted (region restored).
    pub aborted: Vec<PatchId>,
    /// Wall times of the update's work.
    pub timings: FrameTimings,
    /// The conversion work done (uploads, hidden settling, reverts, worker threads).
    pub conversion: ConversionCounts,
    /// The stepping done (frames, substeps, the step budget's debts, contacts).
    pub step: StepCounts,
}

/// Patches in each state, at the end of an update.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize)]
pub struct StateCounts {
    /// Staging.
    pub staging: u32,
    /// Settling.
    pub settling: u32,
    /// Fading in.
    pub fading_in: u32,
    /// Active.
    pub active: u32,
    /// At rest.
    pub at_rest: u32,
    /// Reverting.
    pub reverting: u32,
}

/// Wall times of an update's work, milliseconds.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct FrameTimings {
    /// The conversion work (to granules, hidden settling, to heightfield): what
    /// `ConversionBudget::ms` bounds, with the splice and the take-in of a worker's granules
    /// (allocation) on top.
    pub convert_ms: f64,
    /// The uploads.
    pub upload_ms: f64,
    /// The stepping of the drawn patches (fading in, active).
    pub step_ms: f64,
    /// The hidden settling (part of `convert_ms`).
    pub settle_ms: f64,
    /// The wait for settle threads to keep step with simulated time (part of `convert_ms`
    /// and `settle_ms`).
    pub settle_wait_ms: f64,
}

/// The conversion work of an update.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct ConversionCounts {
    /// Bytes of granule records uploaded.
    pub upload_bytes: usize,
    /// Chunks uploaded.
    pub chunks_uploaded: usize,
    /// Substeps of hidden settling taken, over all settling patches.
    pub settle_substeps: u32,
    /// Particle-substeps (particles x substeps) of hidden settling, over all settling patches:
    /// the work `ConversionBudget::settle_particle_substeps` bounds.
    pub settle_particle_substeps: u64,
    /// Rows of revert depth images rasterised, over all reverting patches: the work
    /// `ConversionBudget::revert_rows` bounds.
    pub revert_rows: u32,
    /// Conversions to granules run within this update (none with `to_granules_thread`).
    pub to_granules_inline: u32,
    /// Conversions to granules started on a worker thread.
    pub to_granules_started: u32,
    /// Conversions to granules from a worker thread taken in (allocated, first chunks
    /// uploaded).
    pub to_granules_finished: u32,
    /// Patches whose conversion and settling started on a worker thread
    /// (`ConversionBudget::settle_thread`).
    pub settle_threads_started: u32,
    /// Patches settled on a worker thread and adopted (they fade in from this update).
    pub settle_threads_finished: u32,
    /// Revert depth images drawn on a worker thread and taken in (spliced this update).
    pub depth_threads_finished: u32,
}

/// The stepping of an update.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct StepCounts {
    /// Backend frames stepped, over all patches (drawn and hidden).
    pub patch_frames: u32,
    /// Substeps of the drawn patches taken, over all drawn patches.
    pub substeps: u32,
    /// Particle-substeps (particles x substeps) of the drawn patches' stepping: the work
    /// `StepBudget::particle_substeps` bounds.
    pub particle_substeps: u64,
    /// Frames due that drawn patches skipped under a `StepBudget`, owing more than
    /// `max_lag_frames` (simulated time they lost against the world's), over all patches.
    pub frames_skipped: u32,
    /// Frames the drawn patches still owe at the end of the update under a `StepBudget` (a
    /// frame begun counts as owed), over all patches.
    pub frames_owed: u32,
    /// Contacts of the frames stepped in this update (drawn and hidden) that found no free
    /// contact-history slot, over all patches.
    pub history_overflow: u64,
    /// The most contact passes one patch frame stepped in this update took (drawn and hidden;
    /// `FrameStats::passes`), 0 when none stepped.
    pub contact_passes: u32,
}
