//! The manager's settings, grouped by what they govern: the pool, the leases, the conversion
//! to granules, the stepping and the revert. Plain public fields, each with its units and
//! default; one [`ManagerSettings::validate`] names a bad field as the scene file spells it.

use crate::convert::Smoothing;
use crate::convert::calibration::Calibration;
use crate::granular::Material;

use super::ManagerError;
use super::budget::{ConversionBudget, StepBudget};

/// How the terrain manager leases, stages, settles, fades in, steps, rests and reverts
/// patches.
///
/// Every field is public and documented with its units and default, in the manner of rapier's
/// `IntegrationParameters`. A scene's `[manager]` table fills them (its keys are named in each
/// group's fields, e.g. `pool.size` is `pool_size`); [`ManagerSettings::validate`] refuses bad
/// values naming the scene's key, e.g. `manager.revert_after_s`.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct ManagerSettings {
    /// The pooled simulations and the patches they hold.
    pub pool: PoolSettings,
    /// How far apart the leases of two patches lie.
    pub lease: LeaseSettings,
    /// Heightfield -> granules: upload, hidden settling, fade-in.
    pub conversion: ConversionSettings,
    /// The stepping of drawn patches: frames per update, rest, blow-ups.
    pub step: StepSettings,
    /// Granules -> heightfield.
    pub revert: RevertSettings,
    /// The granular material. (default: sand)
    pub material: Material,
}

/// The pool of simulations and the patches they hold.
#[derive(Debug, Clone, PartialEq)]
pub struct PoolSettings {
    /// Number of pooled simulations (`pool_size`); the pool handed to
    /// [`super::TerrainManager::new`] must hold exactly this many backends. (default: 10)
    pub size: usize,
    /// Side of a square patch, metres (`patch_size_m`). (default: 16.0)
    pub patch_size_m: f32,
    /// Depth of sand a patch turns into particles, metres (`patch_depth_m`): the bedrock lies
    /// this far below the heightfield, or deeper where `min_depth_d` asks for it
    /// ([`Self::depth_at`]). (default: 2.0)
    pub patch_depth_m: f32,
    /// Least depth of a patch's sand in particle diameters (`min_depth_d`): a patch whose
    /// `patch_depth_m` is thinner at its particle scale (a far patch, a shrunk run) reaches
    /// down this far instead; beds of one or two granules per column do not pack like the
    /// calibration's and gain sand (5-11% at 2-2.75 diameters), and under 2 diameters every
    /// granule is frozen. 0 turns it off. (default: 3.0)
    pub min_depth_d: f32,
    /// Particle scale `s`: the particle diameter in metres of a patch requested without a
    /// scale of its own, and the finest scale the pool's capacity is sized for (a request at a
    /// finer scale would exceed it and is refused). A scene sets it to the finest of its
    /// scale bands (or its fixed `particle_scale_m`). (default: 0.25)
    pub particle_scale_m: f32,
    /// Height of every pooled simulation's neighbour grid, metres, fixed so that every lease
    /// allocates the same capacity; particles above it are clamped into the top cells (slower,
    /// nothing lost). (default: 6.0)
    pub grid_height_m: f32,
    /// Particles (and one body each) reserved in every pooled simulation for objects entering
    /// the patch. (default: 0)
    pub object_reserve_particles: usize,
}

impl Default for PoolSettings {
    fn default() -> Self {
        Self {
            size: 10,
            patch_size_m: 16.0,
            patch_depth_m: 2.0,
            min_depth_d: 3.0,
            particle_scale_m: 0.25,
            grid_height_m: 6.0,
            object_reserve_particles: 0,
        }
    }
}

/// How far apart the leases of two patches lie (the rules are in [`super::lease`]).
#[derive(Debug, Clone, PartialEq)]
pub struct LeaseSettings {
    /// Two live patches whose squares, each grown by this margin, overlap are refused, metres.
    /// It should cover the frozen boundary ring and the border blend (`border_ring` cells);
    /// the manager takes at least `border_ring + 1` heightfield cells
    /// ([`LeaseSettings::margin_m`]). (default: 2.0)
    pub margin_m: f32,
    /// Band of heightfield samples around a patch's square that its lease snapshots and the
    /// revert's border blend smooths, samples. (default: 2)
    pub border_ring: usize,
}

impl Default for LeaseSettings {
    fn default() -> Self {
        Self {
            margin_m: 2.0,
            border_ring: 2,
        }
    }
}

/// Heightfield -> granules: the upload, the hidden settling and the fade-in.
#[derive(Debug, Clone, PartialEq)]
pub struct ConversionSettings {
    /// Bytes of granule records uploaded per frame, over all staging patches together
    /// (`upload_budget_bytes`); at least one 32-byte record. (default: 4 MiB)
    pub upload_budget_bytes_per_frame: usize,
    /// Largest upload chunk, bytes; the chunks are cut at `min(chunk_bytes,
    /// upload_budget_bytes_per_frame)`. (default: 64 KiB)
    pub chunk_bytes: usize,
    /// Frames (20 ms each) a freshly uploaded patch is stepped hidden before it fades in; the
    /// settle ends earlier if the backend reports the patch at rest, but not before the
    /// calibration's settling drag is released
    /// (`resolved_calibration().settling.active_frames()`, 60 by default). (default: 100, 2 s)
    pub settle_frames: u32,
    /// Time over which a settled patch's particles fade in, seconds (`fade_in_s`; 0: at
    /// once). (default: 1.0)
    pub fade_in_s: f64,
    /// Seed of the granule placement. (default: 0)
    pub seed: u64,
    /// The packing constants of the conversion. (default: none, those measured with the
    /// material's model, [`Calibration::for_model`]; see
    /// [`ManagerSettings::resolved_calibration`])
    pub calibration: Option<Calibration>,
    /// How much conversion work (to granules, hidden settling, to heightfield) one update may
    /// do: the stutter budget (see [`ConversionBudget`]). (default: unlimited: each
    /// conversion whole in one update, settling at one frame per frame due)
    pub budget: ConversionBudget,
}

impl Default for ConversionSettings {
    fn default() -> Self {
        Self {
            upload_budget_bytes_per_frame: 4 << 20,
            chunk_bytes: 64 << 10,
            settle_frames: 100,
            fade_in_s: 1.0,
            seed: 0,
            calibration: None,
            budget: ConversionBudget::default(),
        }
    }
}

/// The stepping of the drawn patches: how many frames an update steps, when a patch rests and
/// when it has blown up.
#[derive(Debug, Clone, PartialEq)]
pub struct StepSettings {
    /// Most 20 ms frames stepped in one [`super::TerrainManager::update`]; frames due beyond
    /// it are dropped and counted in the frame report. (default: 2)
    pub max_frames_per_update: u32,
    /// A patch whose kinetic energy per particle exceeds that of a particle moving at this
    /// speed has blown up and is aborted, m/s. (default: 100.0)
    pub max_speed_m_s: f32,
    /// Rest speed override, diameters per `t0` (see `MaterialSpec::rest_speed`); `None` keeps
    /// the material's. (default: None)
    pub rest_speed: Option<f32>,
    /// Rest time override: how long every body must rest for the patch to be at rest, seconds;
    /// `None` keeps the material's. (default: None)
    pub rest_time_s: Option<f32>,
    /// How much stepping of the drawn patches (fading in, active) one update may do (see
    /// [`StepBudget`]). (default: unlimited: every drawn patch steps every frame due)
    pub budget: StepBudget,
}

impl Default for StepSettings {
    fn default() -> Self {
        Self {
            max_frames_per_update: 2,
            max_speed_m_s: 100.0,
            rest_speed: None,
            rest_time_s: None,
            budget: StepBudget::default(),
        }
    }
}

/// Granules -> heightfield: when a patch reverts and how its depth image is drawn.
#[derive(Debug, Clone, PartialEq)]
pub struct RevertSettings {
    /// Time without contact after which a patch (active or at rest) is converted back into
    /// the heightfield, seconds (`revert_after_s`); positive. (default: 120.0)
    pub after_s: f64,
    /// How long past `after_s` a patch that is still moving waits to come to rest before it is
    /// reverted anyway, seconds (reverting sand before it has settled drifts the terrain up).
    /// (default: 30.0)
    pub rest_wait_s: f64,
    /// Depth image of the revert, pixels along x and z. (default: [1024, 1024], the paper's)
    pub resolution: [u32; 2],
    /// What the revert's 3x3 Gaussians smooth: the change the granules made, keeping the
    /// terrain's own relief, or the heights as the paper does. (default:
    /// [`Smoothing::Change`])
    pub smoothing: Smoothing,
}

impl Default for RevertSettings {
    fn default() -> Self {
        Self {
            after_s: 120.0,
            rest_wait_s: 30.0,
            resolution: [1024, 1024],
            smoothing: Smoothing::Change,
        }
    }
}

/// A bad value of `field`.
pub(super) fn invalid(field: &'static str, value: f64, reason: &'static str) -> ManagerError {
    ManagerError::InvalidSetting {
        field,
        value,
        reason,
    }
}

/// `v` must be positive and finite.
pub(super) fn positive(field: &'static str, v: f64) -> Result<(), ManagerError> {
    if v.is_finite() && v > 0.0 {
        Ok(())
    } else {
        Err(invalid(field, v, "must be positive and finite"))
    }
}

/// `v` must be finite and not negative.
fn non_negative(field: &'static str, v: f64) -> Result<(), ManagerError> {
    if v.is_finite() && v >= 0.0 {
        Ok(())
    } else {
        Err(invalid(field, v, "must be finite and not negative"))
    }
}

/// A count of at least one.
pub(super) fn at_least_one(field: &'static str, n: u64) -> Result<(), ManagerError> {
    if n == 0 {
        Err(invalid(field, 0.0, "must be at least 1"))
    } else {
        Ok(())
    }
}

/// A byte count that holds at least one granule record.
fn holds_a_record(field: &'static str, bytes: usize) -> Result<(), ManagerError> {
    if bytes < crate::convert::GRANULE_RECORD_BYTES {
        Err(invalid(
            field,
            bytes as f64,
            "must hold at least one 32-byte granule record",
        ))
    } else {
        Ok(())
    }
}

impl PoolSettings {
    /// Depth of sand of a patch at particle scale `particle_scale_m`, metres:
    /// `patch_depth_m`, or `min_depth_d` diameters where that is deeper.
    pub fn depth_at(&self, particle_scale_m: f32) -> f32 {
        self.patch_depth_m.max(self.min_depth_d * particle_scale_m)
    }

    fn validate(&self) -> Result<(), ManagerError> {
        at_least_one("manager.pool_size", self.size as u64)?;
        positive("manager.patch_size_m", f64::from(self.patch_size_m))?;
        positive("manager.patch_depth_m", f64::from(self.patch_depth_m))?;
        let min_depth = f64::from(self.min_depth_d);
        if !(min_depth.is_finite() && (0.0..=1000.0).contains(&min_depth)) {
            return Err(invalid(
                "manager.min_depth_d",
                min_depth,
                "must be finite, not negative and at most 1000 diameters",
            ));
        }
        positive("manager.particle_scale_m", f64::from(self.particle_scale_m))?;
        if self.patch_size_m < 2.0 * self.particle_scale_m {
            return Err(invalid(
                "manager.patch_size_m",
                f64::from(self.patch_size_m),
                "must be at least two particle diameters",
            ));
        }
        positive("manager.grid_height_m", f64::from(self.grid_height_m))
    }
}

impl ConversionSettings {
    fn validate(&self) -> Result<(), ManagerError> {
        holds_a_record(
            "manager.upload_budget_bytes",
            self.upload_budget_bytes_per_frame,
        )?;
        holds_a_record("manager.chunk_bytes", self.chunk_bytes)?;
        non_negative("manager.fade_in_s", self.fade_in_s)?;
        self.budget.validate()
    }
}

impl StepSettings {
    fn validate(&self) -> Result<(), ManagerError> {
        at_least_one(
            "manager.max_frames_per_update",
            u64::from(self.max_frames_per_update),
        )?;
        positive("manager.max_speed_m_s", f64::from(self.max_speed_m_s))?;
        if let Some(v) = self.rest_speed {
            positive("manager.rest_speed", f64::from(v))?;
        }
        if let Some(v) = self.rest_time_s {
            positive("manager.rest_time_s", f64::from(v))?;
        }
        self.budget.validate()
    }
}

impl RevertSettings {
    fn validate(&self) -> Result<(), ManagerError> {
        positive("manager.revert_after_s", self.after_s)?;
        non_negative("manager.revert_rest_wait_s", self.rest_wait_s)?;
        let fields = [
            "manager.revert_resolution[0]",
            "manager.revert_resolution[1]",
        ];
        for (field, r) in fields.into_iter().zip(self.resolution) {
            if r == 0 || r > 16_384 {
                return Err(invalid(field, f64::from(r), "must be 1 to 16384 pixels"));
            }
        }
        Ok(())
    }
}

impl ManagerSettings {
    /// Refuses NaN, infinite, zero or negative numbers where they make no sense, naming the
    /// field as a scene's `[manager]` table spells it (`manager.revert_after_s`).
    pub fn validate(&self) -> Result<(), ManagerError> {
        self.pool.validate()?;
        non_negative("manager.lease_margin_m", f64::from(self.lease.margin_m))?;
        self.conversion.validate()?;
        self.step.validate()?;
        self.revert.validate()?;
        self.resolved_material()
            .validate()
            .map_err(|e| ManagerError::Material(e.to_string()))
    }

    /// The packing constants the conversions use: the given ones, or those measured with the
    /// material's model.
    pub fn resolved_calibration(&self) -> Calibration {
        self.conversion
            .calibration
            .unwrap_or_else(|| Calibration::for_model(self.material.model))
    }

    /// The material with the rest overrides applied.
    pub fn resolved_material(&self) -> Material {
        let mut m = self.material;
        if let Some(v) = self.step.rest_speed {
            m.rest_speed = v;
        }
        if let Some(v) = self.step.rest_time_s {
            m.rest_time_s = v;
        }
        m
    }

    /// Granules (live and frozen) every pooled simulation holds at most: the columns of the
    /// patch and its two-column ring, each with the calibrated granules of a column of
    /// [`PoolSettings::depth_at`] plus two (the carried fractions, the frozen base and the
    /// ring's rounding).
    pub fn granule_capacity(&self) -> usize {
        self.granule_capacity_at(self.pool.particle_scale_m, self.pool.patch_size_m)
    }

    /// Bodies and particles every pooled simulation is allocated for: the granules of a
    /// full patch at the finest scale, and room for `object_reserve_particles` particles of
    /// objects (and as many bodies). Saturating, as [`Self::granule_capacity`].
    pub fn capacity(&self) -> (usize, usize) {
        let granules = self.granule_capacity();
        let reserve = self.pool.object_reserve_particles;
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
            (cal.granules_per_column(self.pool.depth_at(s) / s).ceil() as usize).saturating_add(2);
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
            .conversion
            .settle_frames
            .max(self.resolved_calibration().settling.active_frames());
        let bytes = self
            .granule_capacity()
            .saturating_mul(crate::convert::GRANULE_RECORD_BYTES);
        let staging = bytes
            .div_ceil(self.conversion.upload_budget_bytes_per_frame.max(1))
            .max(1);
        (settle as usize + staging) as f64 * f64::from(crate::granular::FRAME_DT)
    }
}
