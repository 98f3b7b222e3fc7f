//! The scene's `[manager]` table: the terrain manager's settings ([`ManagerSettings`]) and how
//! the world triggers patches for objects ([`TriggerSpec`]), read from the table's flat keys.
//!
//! ```toml
//! [manager]
//! pool_size = 10
//! patch_size_m = 16.0
//! revert_after_s = 120.0
//! scale_bands = [[0.0, 0.1], [60.0, 0.2], [150.0, 0.4]]
//! ```
//!
//! A key left out keeps the settings' default; the settings are checked by
//! [`ManagerSettings::validate`], which names a bad key as the table spells it.

use serde::Deserialize;

use super::{Scene, SceneError, Validator};
use crate::manager::{ManagerError, ManagerSettings};

/// `[manager]`: the terrain manager's settings and how the world triggers patches.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(from = "ManagerTable")]
pub struct ManagerSpec {
    /// The manager's settings: those the table sets, the others at their defaults; the pool
    /// is sized for the finest scale of `trigger` ([`TriggerSpec::finest_scale`]).
    pub settings: ManagerSettings,
    /// How the world triggers patches for objects.
    pub trigger: TriggerSpec,
}

impl Default for ManagerSpec {
    fn default() -> Self {
        ManagerTable::default().into()
    }
}

/// How the world triggers patches for objects: how far ahead it looks for a contact, and at
/// which particle scale it asks.
#[derive(Debug, Clone, PartialEq)]
pub struct TriggerSpec {
    /// How long before an object's contact with the terrain its patch should be ready,
    /// seconds (`lookahead_s`): the contact is predicted (on its ballistic path from the
    /// current velocity) this far ahead plus the time a patch takes to be ready (its upload
    /// and hidden settling, or the last patch's measured time); a predicted contact requests
    /// a patch centred on it. At most 60. (default: 0.5)
    pub lookahead_s: f32,
    /// Particle scale by camera distance (`scale_bands`): `[[distance_m, particle_scale_m],
    /// ...]` with strictly ascending distances starting at 0; a triggered patch takes the
    /// scale of the last band whose distance is <= the camera's distance to the patch centre
    /// (the paper's scenario 2). (default: [[0.0, 0.1], [60.0, 0.2], [150.0, 0.4]])
    pub scale_bands: Vec<[f32; 2]>,
    /// Fixes the particle scale of every triggered patch, metres (`particle_scale_m`; the
    /// bands are then unused). (default: none)
    pub particle_scale_m: Option<f32>,
}

/// The default `[manager] scale_bands`.
pub const DEFAULT_SCALE_BANDS: [[f32; 2]; 3] = [[0.0, 0.1], [60.0, 0.2], [150.0, 0.4]];

impl Default for TriggerSpec {
    fn default() -> Self {
        Self {
            lookahead_s: 0.5,
            scale_bands: DEFAULT_SCALE_BANDS.to_vec(),
            particle_scale_m: None,
        }
    }
}

impl TriggerSpec {
    /// The particle scale of a triggered patch whose centre is `distance_m` from the camera:
    /// the fixed `particle_scale_m` if given, else the last band at or below the distance (the
    /// first band for a distance below every band).
    pub fn scale_for_distance(&self, distance_m: f32) -> f32 {
        if let Some(s) = self.particle_scale_m {
            return s;
        }
        scale_for_distance(&self.scale_bands, distance_m)
    }

    /// The finest particle scale a triggered patch can get, metres.
    pub fn finest_scale(&self) -> f32 {
        match self.particle_scale_m {
            Some(s) => s,
            None => self
                .scale_bands
                .iter()
                .map(|b| b[1])
                .fold(f32::INFINITY, f32::min),
        }
    }
}

/// The scale of the last band whose distance is <= `distance_m` (the first band's below
/// them all; 0.25 m for no bands).
pub fn scale_for_distance(bands: &[[f32; 2]], distance_m: f32) -> f32 {
    let mut s = bands.first().map_or(0.25, |b| b[1]);
    for b in bands {
        if b[0] <= distance_m {
            s = b[1];
        }
    }
    s
}

/// The `[manager]` keys as a scene file spells them, each where it goes in
/// [`ManagerSettings`] or [`TriggerSpec`].
#[derive(Debug, Default, Deserialize)]
#[serde(deny_unknown_fields, default)]
struct ManagerTable {
    /// `pool.size`.
    pool_size: Option<u32>,
    /// `pool.patch_size_m`.
    patch_size_m: Option<f32>,
    /// `pool.patch_depth_m`.
    patch_depth_m: Option<f32>,
    /// `pool.min_depth_d`.
    min_depth_d: Option<f32>,
    /// `revert.after_s`.
    revert_after_s: Option<f32>,
    /// `conversion.fade_in_s`.
    fade_in_s: Option<f32>,
    /// `conversion.upload_budget_bytes_per_frame`.
    upload_budget_bytes: Option<u64>,
    /// `TriggerSpec::lookahead_s`.
    lookahead_s: Option<f32>,
    /// `TriggerSpec::scale_bands`.
    scale_bands: Option<Vec<[f32; 2]>>,
    /// `TriggerSpec::particle_scale_m`.
    particle_scale_m: Option<f32>,
    /// `conversion.budget.ms`.
    conversion_budget_ms: Option<f32>,
    /// `conversion.budget.settle_particle_substeps`.
    settle_budget_particle_substeps: Option<u64>,
    /// `conversion.budget.revert_rows`.
    revert_budget_rows: Option<u32>,
    /// `conversion.budget.to_granules_thread`.
    to_granules_thread: Option<bool>,
    /// `conversion.budget.settle_thread`.
    settle_thread: Option<bool>,
    /// `step.budget.ms`.
    step_budget_ms: Option<f32>,
    /// `step.budget.particle_substeps`.
    step_budget_particle_substeps: Option<u64>,
    /// `step.budget.max_lag_frames`.
    step_max_lag_frames: Option<u32>,
}

/// Sets `field` to `value` where the table gives one.
fn set<T>(field: &mut T, value: Option<T>) {
    if let Some(v) = value {
        *field = v;
    }
}

impl From<ManagerTable> for ManagerSpec {
    fn from(t: ManagerTable) -> Self {
        let mut trigger = TriggerSpec::default();
        set(&mut trigger.lookahead_s, t.lookahead_s);
        set(&mut trigger.scale_bands, t.scale_bands);
        trigger.particle_scale_m = t.particle_scale_m.or(trigger.particle_scale_m);

        let mut s = ManagerSettings::default();
        let pool = &mut s.pool;
        set(&mut pool.size, t.pool_size.map(|n| n as usize));
        set(&mut pool.patch_size_m, t.patch_size_m);
        set(&mut pool.patch_depth_m, t.patch_depth_m);
        set(&mut pool.min_depth_d, t.min_depth_d);
        pool.particle_scale_m = trigger.finest_scale();
        set(&mut s.revert.after_s, t.revert_after_s.map(f64::from));
        let conversion = &mut s.conversion;
        set(&mut conversion.fade_in_s, t.fade_in_s.map(f64::from));
        set(
            &mut conversion.upload_budget_bytes_per_frame,
            t.upload_budget_bytes
                .map(|b| usize::try_from(b).unwrap_or(usize::MAX)),
        );
        let cb = &mut conversion.budget;
        cb.ms = t.conversion_budget_ms.map(f64::from).or(cb.ms);
        cb.settle_particle_substeps = t
            .settle_budget_particle_substeps
            .or(cb.settle_particle_substeps);
        cb.revert_rows = t.revert_budget_rows.or(cb.revert_rows);
        set(&mut cb.to_granules_thread, t.to_granules_thread);
        set(&mut cb.settle_thread, t.settle_thread);
        let sb = &mut s.step.budget;
        sb.ms = t.step_budget_ms.map(f64::from).or(sb.ms);
        sb.particle_substeps = t.step_budget_particle_substeps.or(sb.particle_substeps);
        set(&mut sb.max_lag_frames, t.step_max_lag_frames);
        ManagerSpec {
            settings: s,
            trigger,
        }
    }
}

impl Scene {
    /// Checks `[manager]`: the trigger's lookahead, scale bands and fixed scale, then the
    /// settings ([`ManagerSettings::validate`]); the error names the first bad key.
    pub(super) fn validate_manager(&self) -> Result<(), SceneError> {
        self.validate_trigger()?;
        self.manager
            .settings
            .validate()
            .map_err(|e| self.manager_error(e))
    }

    fn manager_error(&self, e: ManagerError) -> SceneError {
        match e {
            ManagerError::InvalidSetting {
                field,
                value,
                reason,
            } => self.invalid(field, format!("{reason}, not {value}")),
            e => self.invalid("manager", e.to_string()),
        }
    }

    /// The trigger's scales are checked against `patch_size_m` only where that is valid
    /// (else the settings name it).
    fn validate_trigger(&self) -> Result<(), SceneError> {
        let v = Validator { scene: self };
        let t = &self.manager.trigger;
        let patch = self.manager.settings.pool.patch_size_m;
        let patch_valid = patch.is_finite() && patch > 0.0;
        v.non_negative("manager.lookahead_s", t.lookahead_s)?;
        if t.lookahead_s > 60.0 {
            return Err(self.invalid(
                "manager.lookahead_s",
                format!("{} s is longer than a minute", t.lookahead_s),
            ));
        }
        if t.scale_bands.is_empty() {
            return Err(self.invalid("manager.scale_bands", "needs at least one band"));
        }
        let too_coarse = |s: f32| patch_valid && s * 2.0 > patch;
        for (i, b) in t.scale_bands.iter().enumerate() {
            let f = format!("manager.scale_bands[{i}]");
            v.finite_all(&f, b)?;
            if b[0] < 0.0 {
                return Err(self.invalid(f, format!("distance {} is negative", b[0])));
            }
            if b[1] <= 0.0 {
                return Err(self.invalid(f, format!("scale {} is not positive", b[1])));
            }
            if too_coarse(b[1]) {
                return Err(self.invalid(
                    f,
                    format!(
                        "scale {} is more than half of manager.patch_size_m {patch}",
                        b[1]
                    ),
                ));
            }
            if i > 0 && b[0] <= t.scale_bands[i - 1][0] {
                return Err(self.invalid(
                    f,
                    format!(
                        "distance {} does not follow {} (distances must increase)",
                        b[0],
                        t.scale_bands[i - 1][0]
                    ),
                ));
            }
        }
        if let Some(s) = t.particle_scale_m {
            v.positive("manager.particle_scale_m", s)?;
            if too_coarse(s) {
                return Err(self.invalid(
                    "manager.particle_scale_m",
                    format!("{s} is more than half of manager.patch_size_m {patch}"),
                ));
            }
        }
        Ok(())
    }
}
