//! The terrain manager's conversion budget (issue 6, no stutter): hidden settling in substeps,
//! the revert's depth image in bands of rows, heightfield -> granules on a worker thread.
//! Checked on work counters of the frame report, never on wall time: no update does more
//! than its budget, the sliced patch is bit-identical to the unsliced one after settling and
//! after the revert, and an abort in the middle of a sliced conversion restores the lease.
//!
//! Patches as in `manager_lifecycle.rs`: 5 m at a quarter-metre particle, 0.75 m deep (about
//! 550 granules with the frozen ring).

use glam::Vec3;
use granterra_core::convert::calibration::Calibration;
use granterra_core::convert::{OrthoCamera, depth_render};
use granterra_core::granular::sim::SubstepSlice;
use granterra_core::granular::{
    BackendStats, BodyState, CpuBackend, FrameStats, GranularBackend, GranularError, SimConfig,
    UploadChunk,
};
use granterra_core::manager::*;
use granterra_core::scene::Scene;

mod manager_support;

use manager_support::*;

fn settings(budget: ConversionBudget) -> ManagerSettings {
    let mut cfg = small_patches();
    cfg.revert.after_s = 1.0;
    cfg.conversion.budget = budget;
    cfg
}

/// The CPU backend, counting its sliced calls, failing at a chosen one or reading back a NaN.
#[derive(Debug, Default)]
struct SliceBackend {
    inner: CpuBackend,
    substep_calls: u64,
    fail_at_call: Option<u64>,
    nan_readback: bool,
}

impl GranularBackend for SliceBackend {
    fn allocate(&mut self, config: SimConfig) -> Result<(), GranularError> {
        self.substep_calls = 0;
        self.inner.allocate(config)
    }
    fn upload(&mut self, chunk: &UploadChunk) -> Result<(), GranularError> {
        self.inner.upload(chunk)
    }
    fn step_frame(&mut self) -> Result<FrameStats, GranularError> {
        self.inner.step_frame()
    }
    fn step_substeps(&mut self, max: u32) -> Result<SubstepSlice, GranularError> {
        self.substep_calls += 1;
        if self.fail_at_call == Some(self.substep_calls) {
            return Err(GranularError::NonFinite {
                frame: self.substep_calls,
                body: 3,
            });
        }
        self.inner.step_substeps(max)
    }
    fn wake(&mut self) -> Result<(), GranularError> {
        self.inner.wake()
    }
    fn read_positions(&mut self, out: &mut Vec<[f32; 3]>) -> Result<(), GranularError> {
        self.inner.read_positions(out)?;
        if self.nan_readback {
            out[5] = [f32::NAN; 3];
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

/// A manager of one sliced backend on the rolling terrain.
fn sliced_run(settings: ManagerSettings, backend: SliceBackend) -> Run<SliceBackend> {
    Run::new(settings, vec![backend], rolling())
}

/// Settles, rests and reverts one patch; the positions right after the settle and the
/// heightfield after the revert.
fn cycle(run: &mut Run<SliceBackend>) -> (Vec<[u32; 3]>, Vec<u32>) {
    let id = run.m.request_patch(CENTRE, 0.0).unwrap();
    run.until(id, PatchState::FadingIn, 2000);
    let settled = run.positions(id);
    run.until(id, PatchState::Reverting, 2000);
    run.until(id, PatchState::Free, 200);
    assert_eq!(
        run.last_transition(id),
        (PatchState::Reverting, PatchState::Free, Reason::Reverted)
    );
    (settled, bits(&run.hf))
}

#[test]
fn sliced_conversions_keep_to_the_budget_and_match_the_unsliced_patch_bit_for_bit() {
    let mut whole = sliced_run(
        settings(ConversionBudget::unlimited()),
        SliceBackend::default(),
    );
    let (settled_whole, hf_whole) = cycle(&mut whole);
    let particles = whole
        .reports
        .iter()
        .map(|r| r.particles_active)
        .max()
        .unwrap();
    assert!(particles > 1000, "{particles} particles");
    // Unsliced: the conversion and the first upload in the first update, a whole frame of
    // settling per update, the revert's image whole in one update.
    assert_eq!(whole.reports[0].conversion.to_granules_inline, 1);
    assert!(
        whole
            .reports
            .iter()
            .any(|r| r.conversion.revert_rows == 128)
    );
    let spf = whole
        .reports
        .iter()
        .map(|r| r.conversion.settle_substeps)
        .max()
        .unwrap();
    assert!(spf > 4, "{spf} substeps per frame");

    // Sliced: four substeps of the patch per update, two bands of rows, the conversion to
    // granules on a worker thread.
    let budget = 4 * particles as u64;
    let mut sliced = sliced_run(
        settings(ConversionBudget {
            settle_particle_substeps: Some(budget),
            revert_rows: Some(16),
            to_granules_thread: true,
            settle_thread: false,
            settle_free_running: false,
            ms: None,
        }),
        SliceBackend::default(),
    );
    let (settled_sliced, hf_sliced) = cycle(&mut sliced);
    for (k, r) in sliced.reports.iter().enumerate() {
        assert!(
            r.conversion.settle_particle_substeps <= budget,
            "update {k}: {} particle-substeps of settling (budget {budget})",
            r.conversion.settle_particle_substeps
        );
        assert!(
            r.conversion.settle_substeps <= 4,
            "update {k}: {}",
            r.conversion.settle_substeps
        );
        assert!(
            r.conversion.revert_rows <= 16,
            "update {k}: {} rows",
            r.conversion.revert_rows
        );
        assert_eq!(r.conversion.to_granules_inline, 0, "update {k}");
    }
    let started: u32 = sliced
        .reports
        .iter()
        .map(|r| r.conversion.to_granules_started)
        .sum();
    let finished: u32 = sliced
        .reports
        .iter()
        .map(|r| r.conversion.to_granules_finished)
        .sum();
    assert_eq!((started, finished), (1, 1));
    // The worker's result is taken in at a later update than the one that started it.
    let start = sliced
        .reports
        .iter()
        .position(|r| r.conversion.to_granules_started == 1)
        .unwrap();
    let taken = sliced
        .reports
        .iter()
        .position(|r| r.conversion.to_granules_finished == 1)
        .unwrap();
    assert!(taken > start);
    // The work really was spread: 128 rows in 8 updates, settling over more updates than
    // the unsliced run's.
    let revert_updates = sliced
        .reports
        .iter()
        .filter(|r| r.conversion.revert_rows > 0)
        .count();
    assert_eq!(revert_updates, 8);
    let settle_updates = |run: &Run<SliceBackend>| {
        run.reports
            .iter()
            .filter(|r| r.conversion.settle_substeps > 0)
            .count()
    };
    assert!(
        settle_updates(&sliced) >= settle_updates(&whole) * (spf as usize / 4),
        "{} sliced vs {} whole settle updates",
        settle_updates(&sliced),
        settle_updates(&whole)
    );
    // Same substeps in the same order: the same bed after settling, the same heightfield
    // after the revert.
    assert_eq!(settled_sliced.len(), settled_whole.len());
    assert!(
        settled_sliced == settled_whole,
        "positions after settling differ"
    );
    assert!(hf_sliced == hf_whole, "reverted heightfields differ");
    assert!(
        hf_whole != bits(&rolling()),
        "the revert changed the terrain"
    );
}

#[test]
fn a_fault_in_the_middle_of_a_sliced_settle_restores_the_lease_bit_for_bit() {
    let particles_guess = 2000u64;
    let mut run = sliced_run(
        settings(ConversionBudget {
            settle_particle_substeps: Some(3 * particles_guess),
            ..Default::default()
        }),
        SliceBackend {
            fail_at_call: Some(7),
            ..Default::default()
        },
    );
    let hf0 = rolling();
    let id = run.m.request_patch(CENTRE, 0.0).unwrap();
    run.until(id, PatchState::Settling, 5);
    // A stand-in for anything written in the lease: the abort must undo it.
    let leased = run.m.patch(id).unwrap().leased.unwrap();
    run.hf
        .write_region(leased, &vec![SURFACE + 5.0; leased.w * leased.h])
        .unwrap();
    run.until(id, PatchState::Free, 50);
    assert_eq!(
        run.last_transition(id),
        (PatchState::Settling, PatchState::Free, Reason::Fault)
    );
    assert_eq!(run.m.backend_mut(id).map(|_| ()), None);
    assert!(bits(&run.hf) == bits(&hf0), "restored bit for bit");
    let e = run.last_fault();
    assert!(e.detail.as_deref().unwrap().contains("non-finite"), "{e:?}");
    assert_eq!(run.m.free_slots(), 1);
}

#[test]
fn a_failing_worker_conversion_and_a_bad_read_back_abort_with_the_lease_restored() {
    // The worker's to_granules fails (a negative jitter is refused there).
    let mut s = settings(ConversionBudget {
        to_granules_thread: true,
        ..Default::default()
    });
    s.conversion.calibration = Some(Calibration {
        jitter: -1.0,
        ..Calibration::default()
    });
    let mut run = sliced_run(s, SliceBackend::default());
    let id = run.m.request_patch(CENTRE, 0.0).unwrap();
    run.until(id, PatchState::Free, 500);
    assert_eq!(
        run.last_transition(id),
        (PatchState::Staging, PatchState::Free, Reason::Fault)
    );
    let e = run.last_fault();
    assert!(
        e.detail.as_deref().unwrap().starts_with("to granules: "),
        "{e:?}"
    );
    assert!(bits(&run.hf) == bits(&rolling()));
    assert_eq!(run.m.free_slots(), 1);

    // A NaN read back at the start of a sliced revert: nothing spliced, the lease restored.
    let mut run = sliced_run(
        settings(ConversionBudget {
            revert_rows: Some(8),
            ..Default::default()
        }),
        SliceBackend {
            nan_readback: true,
            ..Default::default()
        },
    );
    let id = run.m.request_patch(CENTRE, 0.0).unwrap();
    run.until(id, PatchState::Free, 2000);
    assert_eq!(
        run.last_transition(id),
        (PatchState::Reverting, PatchState::Free, Reason::Fault)
    );
    assert!(bits(&run.hf) == bits(&rolling()));
}

#[test]
fn a_contact_during_a_sliced_revert_cancels_it_and_the_patch_reverts_later() {
    let mut run = sliced_run(
        settings(ConversionBudget {
            revert_rows: Some(8),
            ..Default::default()
        }),
        SliceBackend::default(),
    );
    let id = run.m.request_patch(CENTRE, 0.0).unwrap();
    run.until(id, PatchState::Reverting, 2000);
    // Three bands drawn, then a contact: the revert is dropped, the patch active again and
    // drawn; nothing was written.
    for _ in 0..3 {
        run.frame();
    }
    assert_eq!(run.state(id), Some(PatchState::Reverting));
    assert_eq!(run.reports.last().unwrap().conversion.revert_rows, 8);
    assert!(run.reports.last().unwrap().reverted.is_empty());
    run.m.notify_contact(id, run.now).unwrap();
    assert_eq!(run.state(id), Some(PatchState::Active));
    assert!(bits(&run.hf) == bits(&rolling()));
    run.frame();
    assert_eq!(run.reports.last().unwrap().conversion.revert_rows, 0);
    assert!(run.reports.last().unwrap().particles_drawn > 1000);
    // It reverts in full (16 bands from the start) once idle again.
    let before = run.reports.len();
    run.until(id, PatchState::Free, 2000);
    let rows: u32 = run.reports[before..]
        .iter()
        .map(|r| r.conversion.revert_rows)
        .sum();
    assert_eq!(rows, 128);
    assert_eq!(
        run.last_transition(id),
        (PatchState::Reverting, PatchState::Free, Reason::Reverted)
    );
    assert!(bits(&run.hf) != bits(&rolling()));
}

#[test]
fn the_sliced_depth_render_is_bit_identical_to_depth_render() {
    // A few hundred particles in a heap, seeded.
    let mut x = 0x1234_5678_u32;
    let mut next = || {
        x ^= x << 13;
        x ^= x >> 17;
        x ^= x << 5;
        x as f32 / u32::MAX as f32
    };
    let positions: Vec<Vec3> = (0..600)
        .map(|_| {
            let (a, b) = (next() * 4.0, next() * 4.0);
            Vec3::new(1.0 + a, 2.0 + 0.5 * next() + 0.2 * (a - 2.0).abs(), 1.5 + b)
        })
        .collect();
    let camera = OrthoCamera {
        min_xz: [0.8, 1.3],
        max_xz: [5.2, 5.7],
        y_camera: 5.0,
        near: 0.05,
        far: 6.0,
    };
    let (w, h) = (97, 61); // the last band is short
    let whole = depth_render(&positions, 0.12, &camera, w, h).unwrap();
    for per_slice in [1, 3, 100] {
        let mut r = SlicedDepthRender::new(positions.clone(), 0.12, camera, w, h).unwrap();
        assert_eq!(r.bands(), 8);
        let mut rows = 0;
        while !r.is_done() {
            rows += r.render_bands(per_slice);
        }
        assert_eq!(rows, h as usize);
        assert_eq!(r.render_bands(1), 0, "nothing left to draw");
        let img = r.into_image();
        assert_eq!((img.width, img.height), (w, h));
        assert!(img.covered() > 1000, "{} pixels covered", img.covered());
        let a: Vec<u32> = img.depth.iter().map(|d| d.to_bits()).collect();
        let b: Vec<u32> = whole.depth.iter().map(|d| d.to_bits()).collect();
        assert!(a == b, "{per_slice} bands per slice");
    }
    // The same refusals as depth_render.
    let mut bad = positions.clone();
    bad[9] = Vec3::new(f32::NAN, 0.0, 0.0);
    assert!(SlicedDepthRender::new(bad, 0.12, camera, w, h).is_err());
    assert!(SlicedDepthRender::new(positions.clone(), 0.0, camera, w, h).is_err());
    assert!(SlicedDepthRender::new(positions, 0.12, camera, 0, h).is_err());
}

#[test]
fn bad_budgets_are_refused_naming_the_field() {
    let bad =
        |b: ConversionBudget| match TerrainManager::new(settings(b), vec![SliceBackend::default()])
        {
            Err(ManagerError::InvalidSetting { field, .. }) => field,
            other => panic!("{other:?}"),
        };
    assert_eq!(
        bad(ConversionBudget {
            ms: Some(0.0),
            ..Default::default()
        }),
        "manager.conversion_budget_ms"
    );
    assert_eq!(
        bad(ConversionBudget {
            ms: Some(f64::NAN),
            ..Default::default()
        }),
        "manager.conversion_budget_ms"
    );
    assert_eq!(
        bad(ConversionBudget {
            settle_particle_substeps: Some(0),
            ..Default::default()
        }),
        "manager.settle_budget_particle_substeps"
    );
    assert_eq!(
        bad(ConversionBudget {
            revert_rows: Some(7),
            ..Default::default()
        }),
        "manager.revert_budget_rows"
    );

    // The scene's [manager] table: the fields reach the settings, bad values name the field.
    let dir = std::env::temp_dir();
    let parse = |t: &str| Scene::parse(t, &dir.join("budget.toml"), &dir);
    let scene = parse(
        "[manager]\nconversion_budget_ms = 3.5\nsettle_budget_particle_substeps = 9000\n\
         revert_budget_rows = 32\nto_granules_thread = true\n",
    )
    .unwrap();
    let b = scene.manager.settings.conversion.budget;
    assert_eq!(
        b,
        ConversionBudget {
            ms: Some(3.5),
            settle_particle_substeps: Some(9000),
            revert_rows: Some(32),
            to_granules_thread: true,
            settle_thread: false,
            settle_free_running: false,
        }
    );
    let default = parse("[manager]\npool_size = 2\n").unwrap();
    assert!(!default.manager.settings.conversion.budget.is_sliced());
    for (text, field) in [
        (
            "conversion_budget_ms = -1.0",
            "manager.conversion_budget_ms",
        ),
        (
            "settle_budget_particle_substeps = 0",
            "manager.settle_budget_particle_substeps",
        ),
        ("revert_budget_rows = 4", "manager.revert_budget_rows"),
    ] {
        let e = parse(&format!("[manager]\n{text}\n"))
            .unwrap_err()
            .to_string();
        assert!(e.contains(field), "{text}: {e}");
    }
}
