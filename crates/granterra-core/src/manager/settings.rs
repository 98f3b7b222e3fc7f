//! The manager's settings: plain public fields, each with its units and default.

use crate::convert::Smoothing;
use crate::convert::calibration::Calibration;
use crate::granular::Material;
use crate::scene::ManagerSpec;

use super::ManagerError;

/// How the terrain manager leases, stages, settles, fades in, rests and reverts patches.
///
/// Every field is public and documented with its units and default, in the manner of rapier's
/// `IntegrationParameters`; [`ManagerSettings::validate`] refuses bad values naming the field.
#[derive(Debug, Clone, PartialEq)]
pub struct ManagerSettings {
    /// Number of pooled simulations; the pool handed to [`super::TerrainManager::new`] must
    /// hold exactly this many backends. (default: 10)
    pub pool_size: usize,
    /// Side of a square patch, metres. (default: 16.0)
    pub patch_size_m: f32,
    /// Depth of sand a patch turns into particles, metres: the bedrock lies this far below the
    /// heightfield, or deeper where `min_depth_d` asks for it ([`Self::depth_at`]).
    /// (default: 2.0)
    pub patch_depth_m: f32,
    /// Least depth of a patch's sand in particle diameters (see the scene's
    /// `manager.min_depth_d`; 0 turns it off). (default: 3.0)
    pub min_depth_d: f32,
    /// Particle scale `s`: the particle diameter in metres, of a patch requested without a
    /// scale of its own, and the finest scale the pool's capacity is sized for (a request at a
    /// finer scale would exceed it and is refused). (default: 0.25)
    pub particle_scale_m: f32,
    /// Time without contact after which a patch (active or at rest) is converted back into the
    /// heightfield, seconds. (default: 120.0)
    pub revert_after_s: f64,
    /// Time over which a settled patch's particles fade in, seconds (0: at once).
    /// (default: 1.0)
    pub fade_in_s: f64,
    /// How long past `revert_after_s` a patch that is still moving waits to come to rest before
    /// it is reverted anyway, seconds (reverting sand before it has settled drifts the terrain
    /// up). (default: 30.0)
    pub revert_rest_wait_s: f64,
    /// Frames (20 ms each) a freshly uploaded patch is stepped hidden before it fades in; the
    /// settle ends earlier if the backend reports the patch at rest, but not before the
    /// calibration's settling drag is released (`resolved_calibration().settling.active_frames()`, 60 by
    /// default). (default: 100, 2 s)
    pub settle_frames: u32,
    /// Bytes of granule records uploaded per frame, over all staging patches together; at
    /// least one 32-byte record. (default: 4 MiB)
    pub upload_budget_bytes_per_frame: usize,
    /// Largest upload chunk, bytes; the chunks are cut at `min(chunk_bytes,
    /// upload_budget_bytes_per_frame)`. (default: 64 KiB)
    pub chunk_bytes: usize,
    /// Rest speed override, diameters per `t0` (see `MaterialSpec::rest_speed`); `None` keeps
    /// the material's. (default: None)
    pub rest_speed: Option<f32>,
    /// Rest time override: how long every body must rest for the patch to be at rest, seconds;
    /// `None` keeps the material's. (default: None)
    pub rest_time_s: Option<f32>,
    /// A patch whose kinetic energy per particle exceeds that of a particle moving at this
    /// speed has blown up and is aborted, m/s. (default: 100.0)
    pub max_speed_m_s: f32,
    /// Two live patches whose squares, each grown by this margin, overlap are refused, metres.
    /// It should cover the frozen boundary ring and the border blend (`border_ring` cells);
    /// the manager takes at least `border_ring + 1` heightfield cells
    /// (`TerrainManager::lease_margin_m`). (default: 2.0)
    pub lease_margin_m: f32,
    /// Height of every pooled simulation's neighbour grid, metres, fixed so that every lease
    /// allocates the same capacity; particles above it are clamped into the top cells (slower,
    /// nothing lost). (default: 6.0)
    pub grid_height_m: f32,
    /// Particles (and one body each) reserved in every pooled simulation for objects entering
    /// the patch. (default: 0)
    pub object_reserve_particles: usize,
    /// Depth image of the revert (granules -> heightfield), pixels along x and z.
    /// (default: [1024, 1024], the paper's)
    pub revert_resolution: [u32; 2],
    /// Width of the border blend after the splice, heightfield samples. (default: 2)
    pub border_ring: usize,
    /// What the revert's 3x3 Gaussians smooth: the change the granules made, keeping the
    /// terrain's own relief, or the heights as the paper does. (default:
    /// [`Smoothing::Change`])
    pub revert_smoothing: Smoothing,
    /// Most 20 ms frames stepped in one [`super::TerrainManager::update`]; frames due beyond
    /// it are dropped and counted in the frame report. (default: 2)
    pub max_frames_per_update: u32,
    /// How much conversion work (to granules, hidden settling, to heightfield) one update may
    /// do: the stutter budget (see [`ConversionBudget`]). (default: unlimited, the old
    /// behaviour: each conversion whole in one update, settling at one frame per frame due)
    pub conversion_budget: ConversionBudget,
    /// How much stepping of the drawn patches (fading in, active) one update may do (see
    /// [`StepBudget`]). (default: unlimited: every drawn patch steps every frame due)
    pub step_budget: StepBudget,
    /// Seed of the granule placement. (default: 0)
    pub seed: u64,
    /// The granular material. (default: sand)
    pub material: Material,
    /// The packing constants of the conversion. (default: none, those measured with the
    /// material's model, [`Calibration::for_model`]; see [`Self::resolved_calibration`])
    pub calibration: Option<Calibration>,
}

/// The per-update budget of conversion work, so that no frame stutters while a patch is
/// converted (issue 6: worst conversion frame at most 1.25 x the median frame).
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
/// [`super::FrameReport::step_frames_skipped`]. Each owing patch takes at least one substep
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
        positive_ms("manager.step_budget_ms", self.ms)?;
        if self.particle_substeps == Some(0) {
            return Err(at_least_one("manager.step_budget_particle_substeps"));
        }
        if self.max_lag_frames == 0 {
            return Err(at_least_one("manager.step_max_lag_frames"));
        }
        Ok(())
    }
}

/// A wall-time budget, where set, must be positive and finite.
fn positive_ms(field: &'static str, ms: Option<f64>) -> Result<(), ManagerError> {
    match ms {
        Some(v) if !(v.is_finite() && v > 0.0) => Err(ManagerError::InvalidSetting {
            field,
            value: v,
            reason: "must be positive and finite",
        }),
        _ => Ok(()),
    }
}

/// A count of zero where at least one is needed.
fn at_least_one(field: &'static str) -> ManagerError {
    ManagerError::InvalidSetting {
        field,
        value: 0.0,
        reason: "must be at least 1",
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
        positive_ms("manager.conversion_budget_ms", self.ms)?;
        if self.settle_particle_substeps == Some(0) {
            return Err(at_least_one("manager.settle_budget_particle_substeps"));
        }
        if let Some(r) = self.revert_rows {
            if (r as usize) < super::DEPTH_BAND_ROWS {
                return Err(ManagerError::InvalidSetting {
                    field: "manager.revert_budget_rows",
                    value: f64::from(r),
                    reason: "must be at least one band of 8 rows",
                });
            }
        }
        Ok(())
    }
}

impl Default for ManagerSettings {
    fn default() -> Self {
        Self {
            pool_size: 10,
            patch_size_m: 16.0,
            patch_depth_m: 2.0,
            min_depth_d: 3.0,
            particle_scale_m: 0.25,
            revert_after_s: 120.0,
            revert_rest_wait_s: 30.0,
            fade_in_s: 1.0,
            settle_frames: 100,
            upload_budget_bytes_per_frame: 4 << 20,
            chunk_bytes: 64 << 10,
            rest_speed: None,
            rest_time_s: None,
            max_speed_m_s: 100.0,
            lease_margin_m: 2.0,
            grid_height_m: 6.0,
            object_reserve_particles: 0,
            revert_resolution: [1024, 1024],
            border_ring: 2,
            revert_smoothing: Smoothing::Change,
            max_frames_per_update: 2,
            conversion_budget: ConversionBudget::default(),
            step_budget: StepBudget::default(),
            seed: 0,
            material: Material::default(),
            calibration: None,
        }
    }
}

impl ManagerSettings {
    /// The settings of a scene's `[manager]` table (the fields it lacks keep their defaults).
    pub fn from_spec(spec: &ManagerSpec) -> Self {
        Self {
            particle_scale_m: spec.finest_scale(),
            pool_size: spec.pool_size as usize,
            patch_size_m: spec.patch_size_m,
            patch_depth_m: spec.patch_depth_m,
            min_depth_d: spec.min_depth_d,
            revert_after_s: f64::from(spec.revert_after_s),
            fade_in_s: f64::from(spec.fade_in_s),
            upload_budget_bytes_per_frame: spec.upload_budget_bytes as usize,
            conversion_budget: ConversionBudget {
                ms: spec.conversion_budget_ms.map(f64::from),
                settle_particle_substeps: spec.settle_budget_particle_substeps,
                revert_rows: spec.revert_budget_rows,
                to_granules_thread: spec.to_granules_thread,
                settle_thread: spec.settle_thread,
                settle_free_running: false,
            },
            step_budget: StepBudget {
                ms: spec.step_budget_ms.map(f64::from),
                particle_substeps: spec.step_budget_particle_substeps,
                max_lag_frames: spec.step_max_lag_frames,
            },
            ..Self::default()
        }
    }

    /// The packing constants the conversions use: the given ones, or those measured with the
    /// material's model.
    pub fn resolved_calibration(&self) -> Calibration {
        self.calibration
            .unwrap_or_else(|| Calibration::for_model(self.material.model))
    }

    /// The material with the rest overrides applied.
    pub fn resolved_material(&self) -> Material {
        let mut m = self.material;
        if let Some(v) = self.rest_speed {
            m.rest_speed = v;
        }
        if let Some(v) = self.rest_time_s {
            m.rest_time_s = v;
        }
        m
    }

    /// Refuses NaN, infinite, zero or negative numbers where they make no sense, naming the
    /// field.
    pub fn validate(&self) -> Result<(), ManagerError> {
        let bad = |field: &'static str, value: f64, reason: &'static str| {
            Err(ManagerError::InvalidSetting {
                field,
                value,
                reason,
            })
        };
        let pos = |field: &'static str, v: f64| {
            if v.is_finite() && v > 0.0 {
                Ok(())
            } else {
                bad(field, v, "must be positive and finite")
            }
        };
        let non_neg = |field: &'static str, v: f64| {
            if v.is_finite() && v >= 0.0 {
                Ok(())
            } else {
                bad(field, v, "must be finite and not negative")
            }
        };
        if self.pool_size == 0 {
            return bad("manager.pool_size", 0.0, "must be at least 1");
        }
        pos("manager.patch_size_m", f64::from(self.patch_size_m))?;
        pos("manager.patch_depth_m", f64::from(self.patch_depth_m))?;
        let min_depth = f64::from(self.min_depth_d);
        if !(min_depth.is_finite() && (0.0..=1000.0).contains(&min_depth)) {
            return bad(
                "manager.min_depth_d",
                min_depth,
                "must be finite, not negative and at most 1000 diameters",
            );
        }
        pos("manager.particle_scale_m", f64::from(self.particle_scale_m))?;
        if self.patch_size_m < 2.0 * self.particle_scale_m {
            return bad(
                "manager.patch_size_m",
                f64::from(self.patch_size_m),
                "must be at least two particle diameters",
            );
        }
        non_neg("manager.revert_after_s", self.revert_after_s)?;
        non_neg("manager.revert_rest_wait_s", self.revert_rest_wait_s)?;
        non_neg("manager.fade_in_s", self.fade_in_s)?;
        if self.upload_budget_bytes_per_frame < crate::convert::GRANULE_RECORD_BYTES {
            return bad(
                "manager.upload_budget_bytes_per_frame",
                self.upload_budget_bytes_per_frame as f64,
                "must hold at least one 32-byte granule record",
            );
        }
        if self.chunk_bytes < crate::convert::GRANULE_RECORD_BYTES {
            return bad(
                "manager.chunk_bytes",
                self.chunk_bytes as f64,
                "must hold at least one 32-byte granule record",
            );
        }
        if let Some(v) = self.rest_speed {
            pos("manager.rest_speed", f64::from(v))?;
        }
        if let Some(v) = self.rest_time_s {
            pos("manager.rest_time_s", f64::from(v))?;
        }
        pos("manager.max_speed_m_s", f64::from(self.max_speed_m_s))?;
        non_neg("manager.lease_margin_m", f64::from(self.lease_margin_m))?;
        pos("manager.grid_height_m", f64::from(self.grid_height_m))?;
        for (i, r) in self.revert_resolution.iter().enumerate() {
            if *r == 0 || *r > 16_384 {
                return bad(
                    if i == 0 {
                        "manager.revert_resolution[0]"
                    } else {
                        "manager.revert_resolution[1]"
                    },
                    f64::from(*r),
                    "must be 1 to 16384 pixels",
                );
            }
        }
        self.conversion_budget.validate()?;
        self.step_budget.validate()?;
        if self.max_frames_per_update == 0 {
            return bad("manager.max_frames_per_update", 0.0, "must be at least 1");
        }
        self.resolved_material()
            .validate()
            .map_err(|e| ManagerError::Material(e.to_string()))?;
        Ok(())
    }

    /// Granules (live and frozen) every pooled simulation holds at most: the columns of the
    /// patch and its two-column ring, each with the calibrated granules of a column of
    /// [`Self::depth_at`] plus two (the carried fractions, the frozen base and the ring's
    /// rounding).
    pub fn granule_capacity(&self) -> usize {
        self.granule_capacity_at(self.particle_scale_m, self.patch_size_m)
    }

    /// Bodies and particles every pooled simulation is allocated for: the granules of a
    /// full patch at the finest scale, and room for `object_reserve_particles` particles of
    /// objects (and as many bodies). Saturating, as [`Self::granule_capacity`].
    pub fn capacity(&self) -> (usize, usize) {
        let granules = self.granule_capacity();
        let reserve = self.object_reserve_particles;
        (
            granules.saturating_add(reserve),
            granules
                .saturating_mul(crate::granular::state::GRANULE_PARTICLES)
                .saturating_add(reserve),
        )
    }

    /// Granules a patch of side `size_m` at particle scale `particle_scale_m` needs at most
    /// (see [`Self::granule_capacity`]).
    pub fn granule_capacity_at(&self, particle_scale_m: f32, size_m: f32) -> usize {
        let cal = self.resolved_calibration();
        let s = particle_scale_m;
        let n_cols = (size_m / s / cal.column_spacing).floor() as usize;
        let side =
            n_cols.saturating_add(2 * crate::convert::ToGranulesOptions::default().ring_columns);
        let per_column =
            (cal.granules_per_column(self.depth_at(s) / s).ceil() as usize).saturating_add(2);
        // Saturating: an absurdly fine scale is refused by the world's memory check, not
        // wrapped.
        side.saturating_mul(side).saturating_mul(per_column)
    }

    /// The least time from a request to a patch that takes objects in, seconds, in 20 ms
    /// frames: its upload at `upload_budget_bytes_per_frame` (a full patch's granule records,
    /// at least one frame) and its hidden settling (`settle_frames`, or the calibration's
    /// settling drag where that lasts longer). A conversion budget stretches the settling
    /// beyond this; [`super::TerrainManager::ready_estimate_s`] takes that from the last
    /// patch.
    pub fn nominal_ready_s(&self) -> f64 {
        let settle = self
            .settle_frames
            .max(self.resolved_calibration().settling.active_frames());
        let bytes = self
            .granule_capacity()
            .saturating_mul(crate::convert::GRANULE_RECORD_BYTES);
        let staging = bytes
            .div_ceil(self.upload_budget_bytes_per_frame.max(1))
            .max(1);
        (settle as usize + staging) as f64 * f64::from(crate::granular::FRAME_DT)
    }

    /// Depth of sand of a patch at particle scale `particle_scale_m`, metres:
    /// `patch_depth_m`, or `min_depth_d` diameters where that is deeper.
    pub fn depth_at(&self, particle_scale_m: f32) -> f32 {
        self.patch_depth_m.max(self.min_depth_d * particle_scale_m)
    }
}
