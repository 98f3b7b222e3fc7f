//! What the terrain-manager test files share: the small patches (5 m at a quarter-metre
//! particle, 0.75 m deep: about 550 granules with the frozen ring), their terrains, and a
//! driver that steps a manager frame by frame keeping every event and report.
#![allow(dead_code)] // each test file uses its own subset

use granterra_core::granular::GranularBackend;
use granterra_core::heightfield::Heightfield;
use granterra_core::manager::*;

pub const SURFACE: f32 = 3.0;
pub const S: f32 = 0.25;
pub const DT: f64 = 0.02;
pub const CENTRE: [f32; 2] = [6.0, 6.0];

pub fn flat() -> Heightfield {
    Heightfield::from_vec(24, 24, 0.5, vec![SURFACE; 24 * 24]).unwrap()
}

/// A gently rolling heightfield (so a restore has something to get wrong).
pub fn rolling() -> Heightfield {
    let mut d = Vec::with_capacity(24 * 24);
    for z in 0..24 {
        for x in 0..24 {
            d.push(SURFACE + 0.1 * (x as f32 * 0.7).sin() + 0.07 * (z as f32 * 0.45).cos());
        }
    }
    Heightfield::from_vec(24, 24, 0.5, d).unwrap()
}

/// The small patch's settings (one slot, reverting after a minute): files override fields.
pub fn small_patches() -> ManagerSettings {
    ManagerSettings {
        pool: PoolSettings {
            size: 1,
            patch_size_m: 5.0,
            patch_depth_m: 0.75,
            particle_scale_m: S,
            grid_height_m: 2.5,
            ..Default::default()
        },
        conversion: ConversionSettings {
            settle_frames: 20,
            fade_in_s: 0.2,
            ..Default::default()
        },
        step: StepSettings {
            rest_speed: Some(0.05),
            rest_time_s: Some(0.2),
            ..Default::default()
        },
        revert: RevertSettings {
            after_s: 60.0,
            resolution: [128, 128],
            ..Default::default()
        },
        ..Default::default()
    }
}

/// The heights as bits, for bit-for-bit comparisons.
pub fn bits(hf: &Heightfield) -> Vec<u32> {
    hf.data().iter().map(|h| h.to_bits()).collect()
}

/// Drives a manager frame by frame, keeping every event and report.
pub struct Run<B: GranularBackend> {
    pub m: TerrainManager<B>,
    pub hf: Heightfield,
    pub now: f64,
    pub events: Vec<ManagerEvent>,
    pub reports: Vec<FrameReport>,
}

impl<B: GranularBackend> Run<B> {
    pub fn new(settings: ManagerSettings, pool: Vec<B>, hf: Heightfield) -> Self {
        Self {
            m: TerrainManager::new(settings, pool).unwrap(),
            hf,
            now: 0.0,
            events: Vec::new(),
            reports: Vec::new(),
        }
    }

    pub fn frame(&mut self) -> &FrameReport {
        self.now += DT;
        let r = self.m.update(&mut self.hf, self.now, DT);
        self.events.extend(self.m.events_drain());
        self.reports.push(r);
        self.reports.last().unwrap()
    }

    pub fn state(&self, id: PatchId) -> Option<PatchState> {
        self.m.patch(id).map(|p| p.state)
    }

    /// Steps until `id` is in `state` (or gone, for `Free`). A worker thread may still be
    /// converting, so a frame that waits on it sleeps a moment; panics after `max` frames.
    pub fn until(&mut self, id: PatchId, state: PatchState, max: u32) {
        for _ in 0..max {
            let s = self.state(id);
            if s == Some(state) || (state == PatchState::Free && s.is_none()) {
                return;
            }
            if s == Some(PatchState::Staging) && self.m.patch(id).unwrap().region.is_none() {
                std::thread::sleep(std::time::Duration::from_millis(2));
            }
            self.frame();
        }
        panic!(
            "{id} not {state:?} after {max} frames: {:?}; events {:?}",
            self.m.patch(id),
            self.events
        );
    }

    /// Every transition of `id`, in order.
    pub fn transitions(&self, id: PatchId) -> Vec<(PatchState, PatchState, Reason)> {
        self.events
            .iter()
            .filter(|e| e.patch == Some(id) && e.kind == EventKind::Transition)
            .map(|e| (e.from.unwrap(), e.to.unwrap(), e.reason))
            .collect()
    }

    /// The last fault logged (an abort's event, with its message in `detail`).
    pub fn last_fault(&self) -> &ManagerEvent {
        self.events
            .iter()
            .rev()
            .find(|e| e.reason == Reason::Fault)
            .expect("a fault was logged")
    }

    /// The last transition of `id`.
    pub fn last_transition(&self, id: PatchId) -> (PatchState, PatchState, Reason) {
        *self.transitions(id).last().unwrap()
    }

    /// The patch's particle positions as bits.
    pub fn positions(&mut self, id: PatchId) -> Vec<[u32; 3]> {
        let mut p = Vec::new();
        self.m.read_positions(id, &mut p).unwrap();
        p.iter().map(|v| v.map(f32::to_bits)).collect()
    }
}
