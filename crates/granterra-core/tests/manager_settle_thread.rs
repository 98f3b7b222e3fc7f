//! The settle thread (`ConversionBudget::settle_thread`, issue 6: conversion without stutter):
//! a patch converted, uploaded and settled on a worker thread in a CPU simulation of its own,
//! adopted settled by its pooled backend, and the revert's depth image drawn on a worker
//! thread. Checked on states, counters and bits, never on wall
//! time: the adopted patch is bit-identical to the one settled in frames, after settling and
//! after its revert; in lock step it takes the simulated frames the settle takes in frames;
//! free-running it settles while no simulated time passes; a fault on the worker aborts the
//! patch with its lease restored; a backend that cannot adopt settles in frames.
//!
//! Patches as in `manager_lifecycle.rs`: 5 m at a quarter-metre particle, 0.75 m deep, with
//! the default calibration (its settling drag: no patch is shown before 60 frames).

use granterra_core::convert::calibration::Calibration;
use granterra_core::granular::{
    BackendStats, BodyState, CpuBackend, FrameStats, GranularBackend, GranularError, SimConfig,
    UploadChunk,
};
use granterra_core::manager::*;

mod manager_support;

use manager_support::*;

fn settings(settle_thread: bool, free_running: bool) -> ManagerSettings {
    let mut cfg = small_patches();
    cfg.revert.after_s = 1.0;
    cfg.conversion.budget = ConversionBudget {
        settle_thread,
        settle_free_running: free_running,
        ..Default::default()
    };
    cfg
}

/// One patch's cycle: the update index at which it faded in, its positions then, its
/// transitions and the heightfield after the revert.
struct Cycle {
    faded_at: usize,
    settled: Vec<[u32; 3]>,
    transitions: Vec<(PatchState, PatchState, Reason)>,
    hf: Vec<u32>,
}

fn cycle<B: GranularBackend>(run: &mut Run<B>) -> Cycle {
    let id = run.m.request_patch(CENTRE, 0.0).unwrap();
    run.until(id, PatchState::FadingIn, 3000);
    let faded_at = run.reports.len();
    let settled = run.positions(id);
    run.until(id, PatchState::Reverting, 3000);
    run.until(id, PatchState::Free, 300);
    Cycle {
        faded_at,
        settled,
        transitions: run.transitions(id),
        hf: bits(&run.hf),
    }
}

fn sum(run: &Run<impl GranularBackend>, f: impl Fn(&FrameReport) -> u64) -> u64 {
    run.reports.iter().map(f).sum()
}

#[test]
fn a_patch_settled_on_a_thread_in_lock_step_is_the_patch_settled_in_frames() {
    let mut frames = Run::new(settings(false, false), vec![CpuBackend::new()], rolling());
    let a = cycle(&mut frames);
    let mut thread = Run::new(settings(true, false), vec![CpuBackend::new()], rolling());
    let b = cycle(&mut thread);

    // The whole conversion went to the worker: nothing converted, uploaded or settled in
    // the frames.
    assert_eq!(
        sum(&thread, |r| u64::from(r.conversion.settle_threads_started)),
        1
    );
    assert_eq!(
        sum(&thread, |r| u64::from(r.conversion.settle_threads_finished)),
        1
    );
    assert_eq!(
        sum(&thread, |r| u64::from(r.conversion.to_granules_inline)),
        0
    );
    assert_eq!(sum(&thread, |r| r.conversion.chunks_uploaded as u64), 0);
    assert_eq!(
        sum(&frames, |r| u64::from(r.conversion.settle_threads_started)),
        0
    );
    // The worker's settling is booked in the update that takes it in.
    assert_eq!(
        sum(&thread, |r| r.conversion.settle_particle_substeps),
        sum(&frames, |r| r.conversion.settle_particle_substeps)
    );

    // The revert's depth image was drawn on a worker thread: taken in whole (128 rows) in
    // one update, none drawn in bands.
    let rows: Vec<u32> = thread
        .reports
        .iter()
        .map(|r| r.conversion.revert_rows)
        .filter(|&r| r > 0)
        .collect();
    assert_eq!(rows, vec![128]);
    assert_eq!(
        sum(&thread, |r| u64::from(r.conversion.depth_threads_finished)),
        1
    );
    assert_eq!(
        sum(&frames, |r| u64::from(r.conversion.depth_threads_finished)),
        0
    );
    // The same lifecycle, the same bed bit for bit, the same reverted heightfield.
    assert_eq!(b.transitions, a.transitions);
    assert!(!a.settled.is_empty());
    assert!(b.settled == a.settled, "positions after settling differ");
    assert!(b.hf == a.hf, "reverted heightfields differ");
    assert!(a.hf != bits(&rolling()), "the revert changed the terrain");

    // Lock step: never sooner than the settle's frames (the drag's 60) of simulated time,
    // and at most a frame or two later than in frames.
    assert!(a.faded_at >= 60, "faded in after {} updates", a.faded_at);
    assert!(
        b.faded_at >= a.faded_at && b.faded_at <= a.faded_at + 2,
        "in frames at update {}, on the thread at {}",
        a.faded_at,
        b.faded_at
    );
}

#[test]
fn a_free_running_settle_thread_settles_while_no_simulated_time_passes() {
    let mut reference = Run::new(settings(false, false), vec![CpuBackend::new()], rolling());
    let id = reference.m.request_patch(CENTRE, 0.0).unwrap();
    reference.until(id, PatchState::FadingIn, 3000);
    let settled_in_frames = reference.positions(id);

    let mut run = Run::new(settings(true, true), vec![CpuBackend::new()], rolling());
    let id = run.m.request_patch(CENTRE, 0.0).unwrap();
    // The first update leases the region and starts the worker.
    run.frame();
    assert_eq!(run.reports[0].conversion.settle_threads_started, 1);
    // From here on the clock stands still: updates with no time passing.
    let started = std::time::Instant::now();
    let mut updates = 0u32;
    while run.state(id) == Some(PatchState::Staging) {
        assert!(
            started.elapsed().as_secs() < 300,
            "not settled after {updates} updates without time"
        );
        let r = run.m.update(&mut run.hf, run.now, 0.0);
        assert_eq!(r.frames, 0);
        assert_eq!(
            r.timings.settle_wait_ms, 0.0,
            "a free-running worker is never waited for"
        );
        run.events.extend(run.m.events_drain());
        updates += 1;
        std::thread::sleep(std::time::Duration::from_millis(2));
    }
    assert_eq!(run.state(id), Some(PatchState::FadingIn));
    assert_eq!(
        run.transitions(id),
        vec![
            (PatchState::Free, PatchState::Staging, Reason::Requested),
            (PatchState::Staging, PatchState::Settling, Reason::Uploaded),
            (PatchState::Settling, PatchState::FadingIn, Reason::Settled),
        ]
    );
    // Settled at the first update's time, with the same frames of settling as in frames.
    let fade = run
        .events
        .iter()
        .find(|e| e.to == Some(PatchState::FadingIn))
        .unwrap();
    assert!((fade.time_s - DT).abs() < 1e-9, "{}", fade.time_s);
    assert!(run.positions(id) == settled_in_frames, "positions differ");
}

#[test]
fn faults_on_the_settle_thread_abort_the_patch_with_the_lease_restored() {
    // The worker's to_granules fails (a negative jitter is refused there).
    let mut s = settings(true, false);
    s.conversion.calibration = Some(Calibration {
        jitter: -1.0,
        ..Calibration::default()
    });
    let mut run = Run::new(s, vec![CpuBackend::new()], rolling());
    let id = run.m.request_patch(CENTRE, 0.0).unwrap();
    run.until(id, PatchState::Free, 500);
    let e = run.last_fault();
    assert_eq!(e.from, Some(PatchState::Staging));
    assert!(
        e.detail.as_deref().unwrap().starts_with("to granules: "),
        "{e:?}"
    );
    assert!(bits(&run.hf) == bits(&rolling()));
    assert_eq!(run.m.free_slots(), 1);

    // A runaway energy in the worker's first frame (a speed limit nothing can keep).
    let mut s = settings(true, false);
    s.step.max_speed_m_s = 1e-9;
    let mut run = Run::new(s, vec![CpuBackend::new()], rolling());
    let id = run.m.request_patch(CENTRE, 0.0).unwrap();
    // Something written in the lease in the meantime: the abort must undo it.
    run.frame();
    let leased = run.m.patch(id).unwrap().leased.unwrap();
    run.hf
        .write_region(leased, &vec![SURFACE + 5.0; leased.w * leased.h])
        .unwrap();
    run.until(id, PatchState::Free, 500);
    let e = run.last_fault();
    assert!(
        e.detail.as_deref().unwrap().contains("runaway energy"),
        "{e:?}"
    );
    assert!(bits(&run.hf) == bits(&rolling()), "restored bit for bit");
    assert_eq!(run.m.free_slots(), 1);
    // The slot serves the next lease.
    let mut ok = Run::new(settings(true, false), vec![CpuBackend::new()], rolling());
    let id = ok.m.request_patch(CENTRE, 0.0).unwrap();
    ok.until(id, PatchState::FadingIn, 3000);
}

/// The CPU backend behind a wrapper that keeps the trait's defaults (it cannot adopt).
#[derive(Debug, Default)]
struct NoAdopt(CpuBackend);

impl GranularBackend for NoAdopt {
    fn allocate(&mut self, config: SimConfig) -> Result<(), GranularError> {
        self.0.allocate(config)
    }
    fn upload(&mut self, chunk: &UploadChunk) -> Result<(), GranularError> {
        self.0.upload(chunk)
    }
    fn step_frame(&mut self) -> Result<FrameStats, GranularError> {
        self.0.step_frame()
    }
    fn wake(&mut self) -> Result<(), GranularError> {
        self.0.wake()
    }
    fn read_positions(&mut self, out: &mut Vec<[f32; 3]>) -> Result<(), GranularError> {
        self.0.read_positions(out)
    }
    fn read_bodies(&mut self, out: &mut Vec<BodyState>) -> Result<(), GranularError> {
        self.0.read_bodies(out)
    }
    fn stats(&self) -> BackendStats {
        self.0.stats()
    }
}

#[test]
fn a_backend_that_cannot_adopt_settles_in_its_frames() {
    assert!(CpuBackend::new().can_adopt());
    let mut b = NoAdopt::default();
    assert!(!b.can_adopt());
    assert!(matches!(
        b.adopt(CpuBackend::new()),
        Err(GranularError::Unsupported(_))
    ));
    let mut run = Run::new(settings(true, false), vec![NoAdopt::default()], rolling());
    let id = run.m.request_patch(CENTRE, 0.0).unwrap();
    run.until(id, PatchState::FadingIn, 3000);
    assert_eq!(
        sum(&run, |r| u64::from(r.conversion.settle_threads_started)),
        0
    );
    assert_eq!(sum(&run, |r| u64::from(r.conversion.to_granules_inline)), 1);
    assert!(sum(&run, |r| u64::from(r.conversion.settle_substeps)) > 0);
}
