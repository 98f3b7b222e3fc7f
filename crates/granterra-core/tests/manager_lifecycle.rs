//! The terrain manager's lifecycle on the CPU backend: every transition (a wake during the
//! fade-in included), staging under a small budget, pool exhaustion, overlaps and merges,
//! abort with restore, the full cycle on flat terrain, a crater surviving the revert, and
//! memory over many cycles.
//!
//! Patches are small (5 m at a quarter-metre particle, 0.75 m deep: about 550 granules with
//! the frozen ring) and settle briefly, so each cycle takes a few seconds.

use granterra_core::granular::{
    BackendStats, BodyState, CpuBackend, FrameStats, GranularBackend, GranularError, SimConfig,
    UploadChunk,
};
use granterra_core::heightfield::Heightfield;
use granterra_core::manager::*;

const SURFACE: f32 = 3.0;
const S: f32 = 0.25;
const DT: f64 = 0.02;
const CENTRE: [f32; 2] = [6.0, 6.0];

fn flat() -> Heightfield {
    Heightfield::from_vec(24, 24, 0.5, vec![SURFACE; 24 * 24]).unwrap()
}

/// A gently rolling heightfield (so a restore has something to get wrong).
fn rolling() -> Heightfield {
    let mut d = Vec::with_capacity(24 * 24);
    for z in 0..24 {
        for x in 0..24 {
            d.push(SURFACE + 0.1 * (x as f32 * 0.7).sin() + 0.07 * (z as f32 * 0.45).cos());
        }
    }
    Heightfield::from_vec(24, 24, 0.5, d).unwrap()
}

fn settings(pool: usize) -> ManagerSettings {
    ManagerSettings {
        pool_size: pool,
        patch_size_m: 5.0,
        patch_depth_m: 0.75,
        particle_scale_m: S,
        settle_frames: 20,
        fade_in_s: 0.2,
        revert_after_s: 60.0,
        revert_resolution: [128, 128],
        grid_height_m: 2.5,
        rest_speed: Some(0.05),
        rest_time_s: Some(0.2),
        ..Default::default()
    }
}

/// A backend wrapping the CPU one that fails on command: an error or a NaN energy at a chosen
/// step, NaN positions at read back, or granules hidden at read back (a crater dug).
#[derive(Default)]
struct TestBackend {
    inner: CpuBackend,
    steps: u64,
    fail_at_step: Option<u64>,
    nan_energy_at_step: Option<u64>,
    nan_readback: bool,
    /// Hide granules whose centroid lies within `radius` (sim units) of (x, z) and above y.
    crater: Option<([f32; 2], f32, f32)>,
}

impl GranularBackend for TestBackend {
    fn allocate(&mut self, config: SimConfig) -> Result<(), GranularError> {
        self.steps = 0;
        self.inner.allocate(config)
    }
    fn upload(&mut self, chunk: &UploadChunk) -> Result<(), GranularError> {
        self.inner.upload(chunk)
    }
    fn step_frame(&mut self) -> Result<FrameStats, GranularError> {
        self.steps += 1;
        if self.fail_at_step == Some(self.steps) {
            return Err(GranularError::NonFinite {
                frame: self.steps,
                body: 7,
            });
        }
        let mut s = self.inner.step_frame()?;
        if self.nan_energy_at_step == Some(self.steps) {
            s.kinetic_energy = f64::NAN;
        }
        Ok(s)
    }
    fn wake(&mut self) -> Result<(), GranularError> {
        self.inner.wake()
    }
    fn read_positions(&mut self, out: &mut Vec<[f32; 3]>) -> Result<(), GranularError> {
        self.inner.read_positions(out)?;
        if self.nan_readback {
            out[3] = [f32::NAN; 3];
        }
        if let Some(([cx, cz], r, y)) = self.crater {
            // Granules are four consecutive particles.
            let all = std::mem::take(out);
            for g in all.chunks(4) {
                let c = g.iter().fold([0.0f32; 3], |a, p| {
                    [a[0] + p[0] / 4.0, a[1] + p[1] / 4.0, a[2] + p[2] / 4.0]
                });
                let d = ((c[0] - cx).powi(2) + (c[2] - cz).powi(2)).sqrt();
                if !(d < r && c[1] > y) {
                    out.extend_from_slice(g);
                }
            }
        }
        Ok(())
    }
    fn read_bodies(&mut self, out: &mut Vec<BodyState>) -> Result<(), GranularError> {
        self.inner.read_bodies(out)
    }
    fn stats(&self) -> BackendStats {
        self.inner.stats()
    }
}

/// Drives a manager frame by frame, keeping every event and report.
struct Run<B: GranularBackend> {
    m: TerrainManager<B>,
    hf: Heightfield,
    now: f64,
    events: Vec<ManagerEvent>,
    reports: Vec<FrameReport>,
}

impl<B: GranularBackend> Run<B> {
    fn new(settings: ManagerSettings, pool: Vec<B>, hf: Heightfield) -> Self {
        Self {
            m: TerrainManager::new(settings, pool).unwrap(),
            hf,
            now: 0.0,
            events: Vec::new(),
            reports: Vec::new(),
        }
    }
    fn frame(&mut self) -> &FrameReport {
        self.now += DT;
        let r = self.m.update(&mut self.hf, self.now, DT);
        self.events.extend(self.m.events_drain());
        self.reports.push(r);
        self.reports.last().unwrap()
    }
    /// Steps until `id` is in `state` (or gone, for `Free`); panics after `max` frames.
    fn until(&mut self, id: PatchId, state: PatchState, max: u32) {
        for _ in 0..max {
            let s = self.m.patch(id).map(|p| p.state);
            if s == Some(state) || (state == PatchState::Free && s.is_none()) {
                return;
            }
            self.frame();
        }
        panic!(
            "{id} not {state:?} after {max} frames: {:?}; events {:?}",
            self.m.patch(id),
            self.events
        );
    }
    fn state(&self, id: PatchId) -> Option<PatchState> {
        self.m.patch(id).map(|p| p.state)
    }
    fn transitions(&self, id: PatchId) -> Vec<(PatchState, PatchState, Reason)> {
        self.events
            .iter()
            .filter(|e| e.patch == Some(id) && e.kind == EventKind::Transition)
            .map(|e| (e.from.unwrap(), e.to.unwrap(), e.reason))
            .collect()
    }
}

fn rms_over(a: &Heightfield, b: &Heightfield, r: granterra_core::heightfield::Rect) -> (f64, f64) {
    let (mut s2, mut s1, mut n) = (0.0, 0.0, 0.0);
    for z in r.z0..r.z1() {
        for x in r.x0..r.x1() {
            let d = f64::from(b.get(x, z) - a.get(x, z));
            s2 += d * d;
            s1 += d;
            n += 1.0;
        }
    }
    ((s2 / n).sqrt(), s1 / n)
}

fn bits(hf: &Heightfield) -> Vec<u32> {
    hf.data().iter().map(|h| h.to_bits()).collect()
}

#[test]
fn a_full_cycle_on_flat_terrain_walks_every_state_and_returns_the_heightfield() {
    let hf0 = flat();
    let mut run = Run::new(
        ManagerSettings {
            revert_after_s: 4.0,
            ..settings(1)
        },
        vec![CpuBackend::new()],
        hf0.clone(),
    );
    let id = run.m.request_patch(CENTRE, 0.0).unwrap();
    assert_eq!(run.state(id), Some(PatchState::Staging));
    assert_eq!(run.m.free_slots(), 0);
    run.until(id, PatchState::Settling, 5);
    let info = run.m.patch(id).unwrap();
    assert_eq!(info.alpha, 0.0, "settling is hidden");
    assert!(info.particles > 1000, "{} particles", info.particles);
    let region = info.region.unwrap();
    let leased = info.leased.unwrap();
    assert!(
        leased.w > region.w && leased.h > region.h,
        "the lease covers the border band"
    );

    run.until(id, PatchState::FadingIn, 30);
    // The fade: alpha rises from 0 to 1 over fade_in_s while the patch steps.
    let mut alphas = Vec::new();
    while run.state(id) == Some(PatchState::FadingIn) {
        alphas.push(run.m.patch(id).unwrap().alpha);
        let r = run.frame().clone();
        if run.state(id) == Some(PatchState::FadingIn) {
            assert!(r.patch_frames_stepped > 0, "a fading patch steps");
        }
    }
    assert!(
        alphas.len() >= 9 && alphas.len() <= 12,
        "{} fade frames",
        alphas.len()
    );
    assert_eq!(alphas[0], 0.0);
    assert!(
        alphas.windows(2).all(|w| w[1] > w[0]),
        "alpha rises: {alphas:?}"
    );
    assert_eq!(run.state(id), Some(PatchState::Active));
    assert_eq!(run.m.patch(id).unwrap().alpha, 1.0);

    run.until(id, PatchState::AtRest, 400);
    // At rest: drawn, not stepped.
    let r = run.frame().clone();
    assert_eq!(run.state(id), Some(PatchState::AtRest));
    assert_eq!(r.patch_frames_stepped, 0);
    assert_eq!(r.particles_active, 0);
    assert!(r.particles_drawn > 1000);
    assert_eq!(r.counts.at_rest, 1);
    assert_eq!(
        run.hf.data(),
        hf0.data(),
        "nothing is written before the revert"
    );

    run.until(id, PatchState::Reverting, 400);
    let marked = run.now;
    assert!(
        marked >= 4.0 - 1e-9,
        "reverted after the idle time, at {marked} s"
    );
    run.until(id, PatchState::Free, 2);
    let rep = run.reports.last().unwrap();
    assert_eq!(rep.reverted.len(), 1);
    assert_eq!(run.m.free_slots(), 1, "the backend is back in the pool");
    assert!(run.m.patches().is_empty());

    assert_eq!(
        run.transitions(id),
        vec![
            (PatchState::Free, PatchState::Staging, Reason::Requested),
            (PatchState::Staging, PatchState::Settling, Reason::Uploaded),
            (PatchState::Settling, PatchState::FadingIn, Reason::Settled),
            (PatchState::FadingIn, PatchState::Active, Reason::FadedIn),
            (PatchState::Active, PatchState::AtRest, Reason::CameToRest),
            (PatchState::AtRest, PatchState::Reverting, Reason::Idle),
            (PatchState::Reverting, PatchState::Free, Reason::Reverted),
        ]
    );
    // The terrain comes back within a fraction of a particle diameter.
    let (rms, mean) = rms_over(&hf0, &run.hf, leased);
    println!(
        "flat round trip: rms {:.4} m, mean {:+.4} m ({:.2} / {:+.2} diameters)",
        rms,
        mean,
        rms / f64::from(S),
        mean / f64::from(S)
    );
    assert!(rms < 0.25 * f64::from(S), "rms {rms} m");
    assert!(mean.abs() < 0.15 * f64::from(S), "mean {mean} m");
    // Outside the lease nothing moved.
    for z in 0..24 {
        for x in 0..24 {
            let inside = x >= leased.x0 && x < leased.x1() && z >= leased.z0 && z < leased.z1();
            if !inside {
                assert_eq!(
                    run.hf.get(x, z),
                    SURFACE,
                    "sample ({x}, {z}) outside the lease"
                );
            }
        }
    }
    // The events encode as events.jsonl lines.
    let line = serde_json::to_string(&run.events[1].to_metrics_event()).unwrap();
    assert!(line.contains("\"kind\":\"patch_transition\""), "{line}");
    assert!(
        line.contains("\"from\":\"staging\"") && line.contains("\"to\":\"settling\""),
        "{line}"
    );
    assert!(
        line.contains("\"reason\":\"uploaded\"") && line.contains("\"patch\":0"),
        "{line}"
    );
}
