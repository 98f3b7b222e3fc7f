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

mod manager_support;

use manager_support::*;

fn settings(pool: usize) -> ManagerSettings {
    let mut cfg = small_patches();
    cfg.pool.size = pool;
    cfg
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

#[test]
fn a_full_cycle_on_flat_terrain_walks_every_state_and_returns_the_heightfield() {
    let hf0 = flat();
    let mut run = Run::new(
        {
            let mut cfg = settings(1);
            cfg.revert.after_s = 4.0;
            cfg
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

    // Settling lasts until the settling drag is released (60 frames by default).
    run.until(id, PatchState::FadingIn, 80);
    // The fade: alpha rises from 0 to 1 over fade_in_s while the patch steps.
    let mut alphas = Vec::new();
    while run.state(id) == Some(PatchState::FadingIn) {
        alphas.push(run.m.patch(id).unwrap().alpha);
        let r = run.frame().clone();
        if run.state(id) == Some(PatchState::FadingIn) {
            assert!(r.step.patch_frames > 0, "a fading patch steps");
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
    assert_eq!(r.step.patch_frames, 0);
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

#[test]
fn contacts_wake_a_resting_patch_keep_a_fading_one_fading_and_cancel_a_revert() {
    let mut run = Run::new(
        {
            let mut cfg = settings(1);
            cfg.revert.after_s = 3.0;
            cfg
        },
        vec![CpuBackend::new()],
        flat(),
    );
    let id = run.m.request_patch(CENTRE, 0.0).unwrap();
    run.until(id, PatchState::FadingIn, 90);
    // A contact during the fade: it keeps fading and stepping, no transition.
    let before = run.transitions(id).len();
    run.m.notify_contact(id, run.now).unwrap();
    assert_eq!(run.state(id), Some(PatchState::FadingIn));
    let a0 = run.m.patch(id).unwrap().alpha;
    let r = run.frame().clone();
    assert_eq!(run.state(id), Some(PatchState::FadingIn));
    assert!(r.step.patch_frames > 0);
    assert!(run.m.patch(id).unwrap().alpha > a0);
    assert_eq!(
        run.transitions(id).len(),
        before,
        "a wake while fading is no transition"
    );
    run.until(id, PatchState::Active, 20);

    // At rest, a contact wakes it back to active, and it steps again.
    run.until(id, PatchState::AtRest, 400);
    let t_contact = run.now;
    run.m.notify_contact(id, t_contact).unwrap();
    assert_eq!(run.state(id), Some(PatchState::Active));
    let r = run.frame().clone();
    assert!(r.step.patch_frames > 0, "a woken patch steps");
    let last = *run.transitions(id).last().unwrap();
    assert!(
        matches!(
            last,
            (PatchState::AtRest, PatchState::Active, Reason::Contact)
                | (PatchState::Active, PatchState::AtRest, Reason::CameToRest)
        ),
        "{last:?}"
    );
    assert!(run.transitions(id).contains(&(
        PatchState::AtRest,
        PatchState::Active,
        Reason::Contact
    )));

    // The contact restarted the idle clock: the revert comes revert_after_s after it.
    run.until(id, PatchState::Reverting, 400);
    assert!(
        run.now >= t_contact + 3.0 - 1e-9,
        "reverting at {} s, contact at {t_contact} s",
        run.now
    );
    // A contact before the conversion cancels the revert.
    run.m.notify_contact(id, run.now).unwrap();
    assert_eq!(run.state(id), Some(PatchState::Active));
    run.frame();
    assert!(run.state(id).is_some(), "the patch was not reverted");
    assert!(run.reports.iter().all(|r| r.reverted.is_empty()));
    assert!(run.transitions(id).contains(&(
        PatchState::Reverting,
        PatchState::Active,
        Reason::Contact
    )));
}

#[test]
fn staging_spreads_the_upload_over_frames_under_the_byte_budget() {
    let budget = 2048; // 64 granule records
    let mut run = Run::new(
        {
            let mut cfg = settings(2);
            cfg.conversion.upload_budget_bytes_per_frame = budget;
            cfg.lease.margin_m = 0.5;
            cfg
        },
        vec![CpuBackend::new(), CpuBackend::new()],
        Heightfield::from_vec(40, 24, 0.5, vec![SURFACE; 40 * 24]).unwrap(),
    );
    let a = run.m.request_patch([5.0, 6.0], 0.0).unwrap();
    let b = run.m.request_patch([14.0, 6.0], 0.0).unwrap();
    let mut frames = 0;
    let mut last_particles = 0;
    while run.state(a) == Some(PatchState::Staging) || run.state(b) == Some(PatchState::Staging) {
        let r = run.frame().clone();
        frames += 1;
        assert!(
            r.conversion.upload_bytes <= budget,
            "{} bytes in one frame",
            r.conversion.upload_bytes
        );
        assert!(r.conversion.upload_bytes > 0, "every staging frame uploads");
        let p = run.m.patch(a).unwrap().particles;
        assert!(p >= last_particles);
        last_particles = p;
        assert!(frames < 100);
    }
    let total: usize = run.reports.iter().map(|r| r.conversion.upload_bytes).sum();
    let particles: usize = run.m.patches().iter().map(|p| p.particles).sum();
    assert_eq!(total, particles / 4 * 32, "every granule uploaded once");
    assert!(
        frames as usize >= total / budget,
        "{frames} frames for {total} bytes"
    );
    // The older patch is served first.
    let up = |id: PatchId| {
        run.events
            .iter()
            .position(|e| e.patch == Some(id) && e.reason == Reason::Uploaded)
            .unwrap()
    };
    assert!(up(a) < up(b));
    assert_eq!(run.state(a), Some(PatchState::Settling));
    assert_eq!(run.state(b), Some(PatchState::Settling));
}

#[test]
fn a_full_pool_overlaps_and_merges_are_events_not_panics() {
    let mut run = Run::new(
        settings(1),
        vec![CpuBackend::new()],
        Heightfield::from_vec(40, 24, 0.5, vec![SURFACE; 40 * 24]).unwrap(),
    );
    let a = run.m.request_patch([5.0, 6.0], 0.0).unwrap();
    // A centre inside the live patch is served by it.
    assert_eq!(run.m.request_patch([6.0, 7.0], 0.0), Ok(a));
    // An overlapping square is refused.
    assert_eq!(
        run.m.request_patch([9.0, 6.0], 0.0),
        Err(ManagerError::Overlap { existing: a })
    );
    // A free square with the pool empty is refused.
    assert_eq!(
        run.m.request_patch([15.0, 6.0], 0.0),
        Err(ManagerError::PoolExhausted { pool_size: 1 })
    );
    let kinds: Vec<(EventKind, Reason)> = run
        .events_now()
        .iter()
        .map(|e| (e.kind, e.reason))
        .collect();
    assert_eq!(
        kinds,
        vec![
            (EventKind::Transition, Reason::Requested),
            (EventKind::Merged, Reason::Merged),
            (EventKind::Refused, Reason::Overlap),
            (EventKind::Refused, Reason::PoolExhausted),
        ]
    );
    assert!(
        run.events
            .iter()
            .any(|e| e.reason == Reason::PoolExhausted && e.patch.is_none())
    );
    assert_eq!(run.m.patches().len(), 1);
    // Bad input is a typed error.
    assert!(matches!(
        run.m.request_patch([f32::NAN, 1.0], 0.0),
        Err(ManagerError::InvalidCenter { .. })
    ));
    assert_eq!(
        run.m.notify_contact(PatchId(99), 0.0),
        Err(ManagerError::NoSuchPatch(PatchId(99)))
    );
    assert!(matches!(
        TerrainManager::new(settings(2), vec![CpuBackend::new()]),
        Err(ManagerError::PoolSize {
            expected: 2,
            got: 1
        })
    ));
    let bad = {
        let mut cfg = settings(1);
        cfg.pool.patch_size_m = f32::NAN;
        cfg
    };
    match TerrainManager::new(bad, vec![CpuBackend::new()]) {
        Err(ManagerError::InvalidSetting { field, .. }) => {
            assert_eq!(field, "manager.patch_size_m")
        }
        other => panic!("{other:?}"),
    }
    // The scene's [manager] table maps onto the settings with the same defaults, the pool
    // sized for the finest of the default scale bands.
    let spec = granterra_core::scene::ManagerSpec::default();
    assert_eq!(
        spec.settings,
        ManagerSettings {
            pool: PoolSettings {
                particle_scale_m: 0.1,
                ..Default::default()
            },
            ..Default::default()
        }
    );
    // A patch outside the terrain is aborted at its first update; nothing is written.
    let mut run2 = Run::new(settings(1), vec![CpuBackend::new()], flat());
    let far = run2.m.request_patch([100.0, 6.0], 0.0).unwrap();
    run2.frame();
    assert_eq!(run2.state(far), None);
    assert_eq!(run2.transitions(far).last().unwrap().2, Reason::Fault);
    assert_eq!(run2.hf.data(), flat().data());
    assert_eq!(run2.m.free_slots(), 1);
}

impl<B: GranularBackend> Run<B> {
    fn events_now(&mut self) -> Vec<ManagerEvent> {
        self.events.extend(self.m.events_drain());
        self.events.clone()
    }
}

/// Runs a patch on the rolling terrain with a test backend until it is aborted; returns the
/// run and the patch.
fn abort_run(backend: TestBackend, scribble: bool) -> (Run<TestBackend>, PatchId, Heightfield) {
    let hf0 = rolling();
    let mut run = Run::new(
        {
            let mut cfg = settings(1);
            cfg.revert.after_s = 0.3;
            cfg
        },
        vec![backend],
        hf0.clone(),
    );
    let id = run.m.request_patch(CENTRE, 0.0).unwrap();
    run.until(id, PatchState::Settling, 5);
    if scribble {
        // A stand-in for a half-written splice: the leased samples are overwritten.
        let leased = run.m.patch(id).unwrap().leased.unwrap();
        let junk = vec![SURFACE + 5.0; leased.w * leased.h];
        run.hf.write_region(leased, &junk).unwrap();
    }
    run.until(id, PatchState::Free, 200);
    (run, id, hf0)
}

#[test]
fn an_aborted_patch_restores_its_region_bit_for_bit() {
    // A backend error while settling.
    let (run, id, hf0) = abort_run(
        TestBackend {
            fail_at_step: Some(5),
            ..Default::default()
        },
        true,
    );
    assert_eq!(bits(&run.hf), bits(&hf0), "restored bit for bit");
    let t = run.transitions(id);
    assert_eq!(
        t.last().unwrap(),
        &(PatchState::Settling, PatchState::Free, Reason::Fault)
    );
    let e = run.last_fault();
    assert!(e.detail.as_deref().unwrap().contains("non-finite"), "{e:?}");
    assert_eq!(
        run.reports.iter().map(|r| r.aborted.len()).sum::<usize>(),
        1
    );
    assert_eq!(run.m.free_slots(), 1, "the backend is back in the pool");

    // A NaN energy reported while fading in or active.
    let (run, id, hf0) = abort_run(
        TestBackend {
            // Past the 60 settling frames of the drag: the patch is drawn by then.
            nan_energy_at_step: Some(75),
            ..Default::default()
        },
        true,
    );
    assert_eq!(bits(&run.hf), bits(&hf0));
    let (from, to, why) = *run.transitions(id).last().unwrap();
    assert!(
        matches!(from, PatchState::FadingIn | PatchState::Active),
        "{from:?}"
    );
    assert_eq!((to, why), (PatchState::Free, Reason::Fault));

    // NaN positions at the read back of the revert.
    let (run, id, hf0) = abort_run(
        TestBackend {
            nan_readback: true,
            ..Default::default()
        },
        false,
    );
    assert_eq!(bits(&run.hf), bits(&hf0));
    assert_eq!(
        *run.transitions(id).last().unwrap(),
        (PatchState::Reverting, PatchState::Free, Reason::Fault)
    );
    // The manager carries on: a new lease on the same slot runs.
    let mut run = run;
    let again = run.m.request_patch(CENTRE, run.now).unwrap();
    run.m.backend_mut(again).unwrap().nan_readback = false;
    run.until(again, PatchState::Settling, 5);
}

#[test]
fn a_crater_dug_in_the_particles_survives_the_revert() {
    let hf0 = flat();
    let mut run = Run::new(
        {
            let mut cfg = settings(1);
            cfg.revert.after_s = 2.0;
            cfg
        },
        vec![TestBackend::default()],
        hf0.clone(),
    );
    let id = run.m.request_patch(CENTRE, 0.0).unwrap();
    run.until(id, PatchState::Active, 110);
    let origin = run.m.patch(id).unwrap().origin_m.unwrap();
    // A crater of 1 m radius, dug 2 diameters deep at the patch centre (sim units).
    let cut = SURFACE - 2.0 * S;
    let sim = |w: f32, o: f32| (w - o) / S;
    run.m.backend_mut(id).unwrap().crater = Some((
        [sim(CENTRE[0], origin.x), sim(CENTRE[1], origin.z)],
        1.0 / S,
        sim(cut, origin.y),
    ));
    run.until(id, PatchState::Free, 400);
    let rep = run.reports.iter().find(|r| !r.reverted.is_empty()).unwrap();
    let splice = &rep.reverted[0].1;
    let c = run.hf.get(12, 12);
    println!(
        "crater floor {c:.3} m (surface {SURFACE}, cut {cut}), volume {:.3} -> {:.3} m^3",
        splice.volume_before_m3, splice.volume_after_m3
    );
    assert!(c < SURFACE - 1.0 * S, "crater floor {c} m");
    assert!(
        c > SURFACE - 0.75 - 0.5 * S,
        "crater floor {c} m below the bedrock"
    );
    assert!(
        splice.volume_after_m3 < splice.volume_before_m3 - 0.5,
        "{splice:?}"
    );
    // Away from the crater the terrain is where it was.
    for (x, z) in [(8usize, 8usize), (16, 8), (8, 16), (16, 16)] {
        let d = run.hf.get(x, z) - SURFACE;
        assert!(d.abs() < 0.4 * S, "({x}, {z}) moved {d} m");
    }
}

/// One cycle of a patch `patch_depth_m` deep on flat ground: the patch's depth as leased and
/// the sand it left, as a percentage of the patch's.
fn thin_cycle(patch_depth_m: f32, min_depth_d: f32) -> (f32, f64) {
    let hf0 = flat();
    let mut run = Run::new(
        {
            let mut cfg = settings(1);
            cfg.pool.patch_depth_m = patch_depth_m;
            cfg.pool.min_depth_d = min_depth_d;
            cfg.revert.after_s = 0.5;
            cfg
        },
        vec![CpuBackend::new()],
        hf0.clone(),
    );
    let id = run.m.request_patch(CENTRE, 0.0).unwrap();
    let info = run.m.patch(id).unwrap();
    let (depth, size) = (info.spec.depth_m, info.spec.size_m);
    run.until(id, PatchState::Free, 600);
    let c = f64::from(hf0.cell_size());
    let gained: f64 = run
        .hf
        .data()
        .iter()
        .zip(hf0.data())
        .map(|(h, h0)| f64::from(h - h0))
        .sum::<f64>()
        * c
        * c;
    (
        depth,
        100.0 * gained / f64::from(size * size * patch_depth_m),
    )
}

#[test]
fn a_thin_patch_reaches_down_to_the_least_depth_and_keeps_its_sand() {
    // 0.5 m of sand at 0.25 m particles: two diameters, one or two granules per column.
    let (deep, kept) = thin_cycle(0.5, 3.0);
    let (thin, gained) = thin_cycle(0.5, 0.0);
    println!(
        "0.5 m at 0.25 m: leased {deep} m deep, sand {kept:+.2}%; without the least depth {thin} m, {gained:+.2}%"
    );
    assert_eq!(deep, 0.75, "three diameters");
    assert_eq!(thin, 0.5);
    assert!(
        kept.abs() < 2.0,
        "{kept:+.2}% of the sand with the least depth"
    );
    assert!(
        gained > kept + 2.0,
        "the two-diameter bed gains {gained:+.2}%, the deeper one {kept:+.2}%"
    );
    // A patch already deeper than the least depth keeps its own.
    let s = {
        let mut cfg = settings(1);
        cfg.pool.patch_depth_m = 1.0;
        cfg
    };
    assert_eq!((s.pool.depth_at(0.25), s.pool.depth_at(0.5)), (1.0, 1.5));
    let bad = {
        let mut cfg = settings(1);
        cfg.pool.min_depth_d = f32::NAN;
        cfg
    };
    match TerrainManager::new(bad, vec![CpuBackend::new()]) {
        Err(e) => assert!(e.to_string().contains("manager.min_depth_d"), "{e}"),
        Ok(_) => panic!("a NaN least depth was taken"),
    }
}

#[test]
fn memory_stays_flat_over_twenty_cycles() {
    let fast = {
        let mut cfg = settings(2);
        cfg.conversion.settle_frames = 25;
        cfg.conversion.fade_in_s = 0.0;
        cfg.revert.after_s = 0.6;
        cfg.conversion.upload_budget_bytes_per_frame = 8 << 10;
        cfg
    };
    let hf = Heightfield::from_vec(40, 24, 0.5, vec![SURFACE; 40 * 24]).unwrap();
    let mut run = Run::new(fast, vec![CpuBackend::new(), CpuBackend::new()], hf);
    let mut seen: Vec<(usize, usize, usize, usize)> = Vec::new();
    let mut cycles = 0;
    while cycles < 20 {
        let a = run.m.request_patch([5.0, 6.0], run.now).unwrap();
        let b = run.m.request_patch([14.5, 6.0], run.now).unwrap();
        run.until(a, PatchState::Settling, 20);
        run.until(b, PatchState::Settling, 20);
        for be in run.m.pool() {
            let sim = be.sim().unwrap();
            let st = sim.state();
            seen.push((
                be.stats().bytes,
                st.particles.position.capacity(),
                st.bodies.position.capacity(),
                sim.grid().cell_count(),
            ));
        }
        run.until(a, PatchState::Free, 200);
        run.until(b, PatchState::Free, 200);
        cycles += 2;
    }
    assert_eq!(seen.len(), 20);
    assert!(
        seen.iter().all(|s| *s == seen[0]),
        "capacities changed: {seen:?}"
    );
    let (bodies, particles) = run.m.capacity();
    assert_eq!(seen[0].1, particles);
    assert_eq!(seen[0].2, bodies);
    let reverted = run
        .events
        .iter()
        .filter(|e| e.reason == Reason::Reverted)
        .count();
    assert_eq!(reverted, 20);
    assert_eq!(run.m.free_slots(), 2);
    // Every revert waited for rest: sand reverted 0.6 s after the request, short of rest,
    // stood a little higher each cycle (0.3 m after ten cycles on one site; reverted after
    // 0.1 s, 2.4 m). The revert is held until the patch rests.
    let from_rest = run
        .events
        .iter()
        .filter(|e| e.to == Some(PatchState::Reverting))
        .all(|e| e.from == Some(PatchState::AtRest) && e.reason == Reason::Idle);
    assert!(from_rest, "a revert did not start from rest");
    let held = run
        .events
        .iter()
        .filter(|e| e.kind == EventKind::RevertHeld)
        .count();
    let drift = run
        .hf
        .data()
        .iter()
        .map(|h| h - SURFACE)
        .fold(0.0f32, |a, d| if d.abs() > a.abs() { d } else { a });
    let mean = run
        .hf
        .data()
        .iter()
        .map(|h| f64::from(h - SURFACE))
        .sum::<f64>()
        / run.hf.data().len() as f64;
    println!(
        "after 10 cycles per site: largest height change {drift:+.3} m, mean {mean:+.4} m; {held} reverts held for rest"
    );
    assert!(run.hf.data().iter().all(|h| h.is_finite()));
    assert!(held > 0, "the short idle time should have held reverts");
    // The mean is the conversion's bias; the largest change is one sample's random walk over
    // ten round trips at the same site (a round trip of this patch alone leaves 0.08 d RMS,
    // 0.02 m, and a mean of -0.001 d: tests/convert_calibrate.rs `measure_patch_geometry`).
    // Measured with the default calibration (the settling drag): +0.260 m at most, +0.0177 m
    // on average over the whole heightfield (4.2 m^3 in 20 cycles), about +1.1% of a
    // patch's sand per cycle. Without the drag (`Calibration::undamped`) +0.237 m and
    // +0.0271 m (+1.7%) (+0.224 / +0.0204 before the frozen ring was placed last); without the
    // hold for rest, 0.3 m at most. The bounds hold that, not less.
    assert!(drift.abs() < 0.3, "drift {drift} m");
    assert!(mean.abs() < 0.025, "mean drift {mean} m");
}

#[test]
fn frames_due_follow_the_accumulated_dt_and_the_excess_is_dropped() {
    let mut hf = flat();
    let mut m = TerrainManager::new(settings(1), vec![CpuBackend::new()]).unwrap();
    // Half frames: one frame due every other update.
    let due: Vec<u32> = (1..=6)
        .map(|k| m.update(&mut hf, 0.01 * k as f64, 0.01).frames)
        .collect();
    assert_eq!(due, vec![0, 1, 0, 1, 0, 1]);
    // A long frame: at most max_frames_per_update (2) stepped, the rest counted as dropped.
    let r = m.update(&mut hf, 0.2, 0.1);
    assert_eq!((r.frames, r.frames_dropped), (2, 3));
    // A bad dt steps nothing.
    let r = m.update(&mut hf, 0.2, f64::NAN);
    assert_eq!((r.frames, r.frames_dropped), (0, 0));
}

#[test]
fn a_request_whose_lease_would_touch_a_live_one_is_refused_up_front() {
    // 20 m x 12 m at 0.5 m cells; a lease reaches 2 samples (1 m) past its square's samples,
    // more than the 0.1 m margin asked for.
    let hf = Heightfield::from_vec(40, 24, 0.5, vec![SURFACE; 40 * 24]).unwrap();
    let settings = {
        let mut cfg = small_patches();
        cfg.pool.size = 2;
        cfg.lease.margin_m = 0.1;
        cfg
    };
    let mut run = Run::new(settings, vec![CpuBackend::new(), CpuBackend::new()], hf);
    // Before any update the manager has not seen the heightfield: the margin as asked.
    assert_eq!(run.m.lease_margin_m(), 0.1);
    let a = run.m.request_patch(CENTRE, 0.0).unwrap();
    run.frame();
    assert!(run.m.patch(a).unwrap().leased.is_some());
    assert_eq!(run.m.lease_margin_m(), 1.5, "2 + 1 cells of 0.5 m");
    // 0.3 m of gap between the squares: more than twice the margin asked for, but the leases
    // would overlap. Refused, with an event, and nothing aborted.
    let near = [CENTRE[0] + 5.3, CENTRE[1]];
    assert!(matches!(
        run.m.request_patch(near, run.now),
        Err(ManagerError::Overlap { existing }) if existing == a
    ));
    run.events.extend(run.m.events_drain());
    assert!(run.events.iter().any(|e| e.reason == Reason::Overlap));
    // Far enough (3.6 m of gap, over twice 1.5): leased, converted, no fault.
    let far = [CENTRE[0] + 8.6, CENTRE[1]];
    let b = run.m.request_patch(far, run.now).unwrap();
    run.until(b, PatchState::Settling, 20);
    let (la, lb) = (
        run.m.patch(a).unwrap().leased.unwrap(),
        run.m.patch(b).unwrap().leased.unwrap(),
    );
    assert!(!la.touches(&lb), "{la:?} touches {lb:?}");
    assert!(!run.events.iter().any(|e| e.reason == Reason::Fault));
}
