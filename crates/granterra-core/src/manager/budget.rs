//! The per-update budgets of the manager's work: conversions ([`ConversionBudget`]) and the
//! drawn patches' stepping ([`StepBudget`]).

use super::ManagerError;
use super::settings::{at_least_one, invalid, positive};

/// The per-update budget of conversion work, so that no frame stutters while a patch is
/// converted.
///
/// Three kinds of work are sliced:
/// - **hidden settling** is stepped in substeps (`GranularBackend::step_substeps`), a frame's
///   rest detection running with its last substep, so a patch settled in slices is
///   bit-identical to one settled in whole frames; it never runs ahead of the frames due (at
///   most that many frames end in an update). Backends that keep the trait's default (the
///   GPU one: a GPU frame is submitted without waiting) step whole frames;
/// - **granules -> heightfield**: the revert's depth image is rasterised in bands of
///   [`super::DEPTH_BAND_ROWS`] rows ([`super::SlicedDepthRender`], bit-identical to
///   [`crate::convert::depth_render`]); the splice runs in one update once the image is whole,
///   and the patch stays drawn until then;
/// - **heightfield -> granules** cannot be cut (`to_granules` is one call): with
///   `to_granules_thread` it runs on a worker thread over a copy of the heightfield, and its
///   result is taken in at the first update after it finished.
///
/// The unit budgets (`settle_particle_substeps`, `revert_rows`) are deterministic and meant
/// for tests and reproducible runs; `ms` is the wall-time budget real runs use. Where both are
/// set, a slice stops at whichever runs out first. Each kind makes at least its smallest step
/// (one substep of one patch, one band of rows) in an update that did none of it yet, so a
/// budget below one step still progresses (and is exceeded by that one step).
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct ConversionBudget {
    /// Wall time per update for hidden settling and rasterising together, milliseconds,
    /// checked after every substep and every band. (default: none, no time limit)
    pub ms: Option<f64>,
    /// Particle-substeps (particles x substeps) of hidden settling per update, over all
    /// settling patches, oldest first. (default: none, no limit)
    pub settle_particle_substeps: Option<u64>,
    /// Rows of the revert's depth image rasterised per update, over all reverting patches, in
    /// whole bands of [`super::DEPTH_BAND_ROWS`]; at least one band. (default: none, the
    /// whole image in one update)
    pub revert_rows: Option<u32>,
    /// Heightfield -> granules on a worker thread (a copy of the heightfield goes with it; a
    /// panic or error there aborts the patch with its region restored). (default: false,
    /// in the patch's first staging update)
    pub to_granules_thread: bool,
    /// The whole hidden part of a patch's conversion off the frame: heightfield -> granules,
    /// allocation, upload and settling on a worker thread (lowest scheduling priority, so it
    /// takes the cores' idle time and yields them to the frame loop), in a CPU simulation of
    /// its own that the pooled backend adopts settled (`GranularBackend::adopt`); the patch
    /// then fades in from the update that takes it in. Bit-identical to the patch settled in
    /// frames. Backends that cannot adopt (the GPU one) settle in their frames as without it.
    /// A revert's depth image is then drawn on a worker thread too, spliced at a later update.
    /// (default: false)
    pub settle_thread: bool,
    /// With `settle_thread`: the worker settles as fast as it can, on wall time. Without it
    /// (the default) it keeps step with simulated time: it is given the frames each update
    /// has due and the update waits while the worker is more than one frame behind, so a
    /// patch takes the simulated time it takes in frames, however fast the frames run. For
    /// frame loops paced to wall time (`granterra run --realtime`). (default: false)
    pub settle_free_running: bool,
}

/// The per-update budget of the drawn patches' stepping, so that a frame loop paced to the
/// display keeps its frame time when the patches need more than the machine gives them
/// (the physics time budget of a real-time engine: a simulation that cannot keep up runs
/// slower than the world instead of stretching the frame).
///
/// Without a budget every drawn patch steps each 20 ms frame due, whole, in the update, and
/// the frame takes what the stepping takes. With one, the frames due are owed to each
/// drawn patch and stepped in substeps (`GranularBackend::step_substeps`: a frame stepped in
/// slices is bit-identical to one stepped whole) while the budget lasts, the patch that owes
/// the most frames first (the one served longest ago among equals). A frame's rest
/// detection, energy check and the move to at rest run when its last substep is taken. A
/// patch owes at most `max_lag_frames` frames: the frames due beyond that are skipped (the
/// patch's clock falls behind the world's, its sand moves in slow motion) and counted in
/// [`super::StepCounts::frames_skipped`]. Each owing patch takes at least one substep
/// per update, so every patch progresses (and a budget below one substep is exceeded by it).
///
/// `ms` runs from the start of the frame where the caller gives it
/// ([`super::TerrainManager::update_in_frame`]: the world's objects and the manager's other
/// work use it up first), else from the start of the update. `particle_substeps` is the
/// deterministic budget for tests and reproducible runs. Backends that keep the trait's
/// default `step_substeps` (the GPU one: a frame is submitted without waiting) step whole
/// frames, and a submission costs little of a wall-time budget.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StepBudget {
    /// Wall time for the drawn patches' stepping, milliseconds from the frame's start.
    /// (default: none, no time limit)
    pub ms: Option<f64>,
    /// Particle-substeps (particles x substeps) of the drawn patches' stepping per update.
    /// (default: none, no limit)
    pub particle_substeps: Option<u64>,
    /// Most frames a drawn patch owes before the frames due beyond are skipped; at least 1.
    /// (default: 2)
    pub max_lag_frames: u32,
}

impl Default for StepBudget {
    fn default() -> Self {
        Self {
            ms: None,
            particle_substeps: None,
            max_lag_frames: 2,
        }
    }
}

impl StepBudget {
    /// No limit: every drawn patch steps every frame due (the default).
    pub fn unlimited() -> Self {
        Self::default()
    }

    /// Whether a limit is set.
    pub fn is_limited(&self) -> bool {
        self.ms.is_some() || self.particle_substeps.is_some()
    }

    /// Refuses a non-positive or non-finite time, zero particle-substeps and a lag under one
    /// frame, naming the field.
    pub fn validate(&self) -> Result<(), ManagerError> {
        if let Some(ms) = self.ms {
            positive("manager.step_budget_ms", ms)?;
        }
        if let Some(n) = self.particle_substeps {
            at_least_one("manager.step_budget_particle_substeps", n)?;
        }
        at_least_one(
            "manager.step_max_lag_frames",
            u64::from(self.max_lag_frames),
        )
    }
}

impl ConversionBudget {
    /// No limit: every conversion whole in one update (the default).
    pub fn unlimited() -> Self {
        Self::default()
    }

    /// Whether any slicing or threading is asked for.
    pub fn is_sliced(&self) -> bool {
        self.ms.is_some()
            || self.settle_particle_substeps.is_some()
            || self.revert_rows.is_some()
            || self.to_granules_thread
            || self.settle_thread
    }

    /// Refuses a non-positive or non-finite time, zero particle-substeps and fewer rows than
    /// one band, naming the field.
    pub fn validate(&self) -> Result<(), ManagerError> {
        if let Some(ms) = self.ms {
            positive("manager.conversion_budget_ms", ms)?;
        }
        if let Some(n) = self.settle_particle_substeps {
            at_least_one("manager.settle_budget_particle_substeps", n)?;
        }
        match self.revert_rows {
            Some(r) if (r as usize) < super::DEPTH_BAND_ROWS => Err(invalid(
                "manager.revert_budget_rows",
                f64::from(r),
                "must be at least one band of 8 rows",
            )),
            _ => Ok(()),
        }
    }
}
