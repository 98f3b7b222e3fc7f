//! The step budget (issue 6, no stutter): the drawn patches' stepping within a per-update
//! budget, a patch that cannot keep up falling behind the world instead of stretching the
//! frame. Checked on work counters of the frame report (the deterministic particle-substep
//! budget), never on wall time: no update steps more than its budget, a patch stepped in
//! slices is bit-identical frame for frame to one stepped whole, the frames due are all
//! accounted for (stepped, skipped or owed, never more owed than the lag allows), and two
//! patches share the budget without either starving.
//!
//! Patches as in `manager_lifecycle.rs` (5 m at a quarter-metre particle, 0.75 m deep), with
//! a rest speed so small that they never come to rest: they step every frame.

use granterra_core::granular::{CpuBackend, GranularBackend};
use granterra_core::heightfield::Heightfield;
use granterra_core::manager::*;

mod manager_support;

use manager_support::*;

fn settings(budget: StepBudget, pool: usize) -> ManagerSettings {
    let mut cfg = small_patches();
    cfg.pool.size = pool;
    cfg.step.rest_speed = Some(1e-9);
    cfg.step.budget = budget;
    cfg
}

/// A pool of one on the rolling terrain, its patch at `CENTRE` settled (fading in).
fn settled_one(budget: StepBudget) -> (Run<CpuBackend>, PatchId) {
    let mut run = Run::new(settings(budget, 1), vec![CpuBackend::new()], rolling());
    let id = run.m.request_patch(CENTRE, 0.0).unwrap();
    run.until(id, PatchState::FadingIn, 2000);
    (run, id)
}

/// Particles and substeps per frame of the patch in a pool of one.
fn load(run: &Run<CpuBackend>) -> (u64, u64) {
    let s = run.m.pool()[0].stats();
    (s.particles as u64, u64::from(s.substeps_per_frame))
}

/// Index of the first report at whose end the patch was drawn (fading in): the drawn frames
/// are the ones stepped in the reports after it.
fn first_drawn(run: &Run<CpuBackend>) -> usize {
    run.reports
        .iter()
        .position(|r| r.counts.fading_in + r.counts.active > 0)
        .unwrap()
}

#[test]
fn a_patch_stepped_within_a_budget_keeps_to_it_and_matches_the_whole_patch_frame_for_frame() {
    // The patch stepped whole: its positions after each of its first drawn frames.
    let (mut whole, id) = settled_one(StepBudget::unlimited());
    let (particles, substeps) = load(&whole);
    assert!(
        particles > 1000 && substeps > 3,
        "{particles} particles, {substeps} substeps"
    );
    let mut reference = Vec::new();
    for _ in 0..12 {
        let r = whole.frame();
        assert_eq!(r.step.patch_frames, 1);
        assert_eq!(r.step.particle_substeps, particles * substeps);
        assert_eq!((r.step.frames_owed, r.step.frames_skipped), (0, 0));
        reference.push(whole.positions(id));
    }

    // The same patch with at most a third of a frame per update (a whole divisor of its
    // substeps, so that some updates end on a frame's end), owing at most two frames.
    let per_update = (1..=substeps / 3)
        .rev()
        .find(|k| substeps % k == 0)
        .unwrap();
    let budget = particles * per_update;
    let (mut sliced, id) = settled_one(StepBudget {
        particle_substeps: Some(budget),
        max_lag_frames: 2,
        ..StepBudget::unlimited()
    });
    let start = first_drawn(&sliced);
    let mut done = 0usize;
    let mut compared = 0;
    let mut updates = 0u64;
    while done < reference.len() {
        let r = sliced.frame().clone();
        updates += 1;
        assert!(updates < 100, "{done} frames in {updates} updates");
        // Never more than the budget, in whole substeps.
        assert!(
            r.step.particle_substeps <= budget,
            "{} particle-substeps over a budget of {budget}",
            r.step.particle_substeps
        );
        assert!(r.step.particle_substeps >= particles, "no substep taken");
        assert!(r.step.frames_owed <= 2, "owes {}", r.step.frames_owed);
        assert!(r.step.patch_frames <= 1);
        done += r.step.patch_frames as usize;
        // Where the update ended on a frame's end: bit-identical to the frame stepped whole.
        if done > 0 && sliced.m.pool()[0].sim().unwrap().frame_progress() == 0 {
            let same = sliced.positions(id) == reference[done - 1];
            assert!(same, "drawn frame {done} differs from the whole patch's");
            compared += 1;
        }
    }
    assert!(compared >= 3, "{compared} frame ends compared");
    // Every frame due is stepped, skipped or still owed; the patch fell behind the world.
    let after = &sliced.reports[start + 1..];
    let stepped: u64 = after.iter().map(|r| u64::from(r.step.patch_frames)).sum();
    let skipped: u64 = after.iter().map(|r| u64::from(r.step.frames_skipped)).sum();
    let owed = u64::from(after.last().unwrap().step.frames_owed);
    assert_eq!(
        stepped + skipped + owed,
        updates,
        "{stepped} + {skipped} + {owed}"
    );
    assert_eq!(stepped, reference.len() as u64);
    assert!(
        skipped >= updates / 2,
        "{skipped} of {updates} frames skipped"
    );
    // The fade is on the world's clock: the patch turned active meanwhile.
    assert_eq!(sliced.state(id), Some(PatchState::Active));
}

#[test]
fn a_budget_below_one_substep_still_steps_one() {
    let (mut run, _) = settled_one(StepBudget {
        particle_substeps: Some(1),
        ..StepBudget::unlimited()
    });
    let (particles, substeps) = load(&run);
    for _ in 0..(2 * substeps) {
        let r = run.frame();
        assert_eq!(r.step.substeps, 1);
        assert_eq!(r.step.particle_substeps, particles);
    }
    let stepped: u32 = run.reports[first_drawn(&run) + 1..]
        .iter()
        .map(|r| r.step.patch_frames)
        .sum();
    assert_eq!(
        stepped,
        2,
        "two frames of {substeps} substeps in {} updates",
        2 * substeps
    );
}

#[test]
fn two_patches_share_the_budget_and_neither_starves() {
    // 24 x 12 m: two small patches 11 m apart, clear of each other's lease margin.
    let mut d = Vec::with_capacity(48 * 24);
    for z in 0..24 {
        for x in 0..48 {
            d.push(SURFACE + 0.1 * (x as f32 * 0.7).sin() + 0.07 * (z as f32 * 0.45).cos());
        }
    }
    let hf = Heightfield::from_vec(48, 24, 0.5, d).unwrap();
    let (probe, _) = settled_one(StepBudget::unlimited());
    let (particles, substeps) = load(&probe);
    // Half a frame of one patch per update, for the two together.
    let budget = particles * substeps / 2;
    let mut run = Run::new(
        settings(
            StepBudget {
                particle_substeps: Some(budget),
                max_lag_frames: 3,
                ..StepBudget::unlimited()
            },
            2,
        ),
        vec![CpuBackend::new(), CpuBackend::new()],
        hf,
    );
    let a = run.m.request_patch([6.0, 6.0], 0.0).unwrap();
    let b = run.m.request_patch([17.0, 6.0], 0.0).unwrap();
    run.until(a, PatchState::FadingIn, 2000);
    run.until(b, PatchState::FadingIn, 2000);
    let frames = |run: &Run<CpuBackend>| -> Vec<u64> {
        run.m
            .pool()
            .iter()
            .map(|k| k.sim().unwrap().frame())
            .collect()
    };
    let before = frames(&run);
    let largest = run
        .m
        .pool()
        .iter()
        .map(|k| k.stats().particles as u64)
        .max()
        .unwrap();
    for _ in 0..40 {
        let r = run.frame();
        // Both patches' slices together: the budget, and at most one substep of the patch
        // that found it spent.
        assert!(
            r.step.particle_substeps <= budget + largest,
            "{}",
            r.step.particle_substeps
        );
        assert!(r.step.frames_owed <= 6);
    }
    let after = frames(&run);
    let gained: Vec<u64> = after.iter().zip(&before).map(|(a, b)| a - b).collect();
    // 40 updates of half a frame: about 20 frames between them, shared evenly.
    let total: u64 = gained.iter().sum();
    assert!((18..=22).contains(&total), "{gained:?}");
    assert!(gained[0].abs_diff(gained[1]) <= 1, "{gained:?}");
}

#[test]
fn bad_step_budgets_are_refused_naming_the_field() {
    for (budget, field) in [
        (
            StepBudget {
                ms: Some(0.0),
                ..StepBudget::unlimited()
            },
            "manager.step_budget_ms",
        ),
        (
            StepBudget {
                ms: Some(f64::NAN),
                ..StepBudget::unlimited()
            },
            "manager.step_budget_ms",
        ),
        (
            StepBudget {
                particle_substeps: Some(0),
                ..StepBudget::unlimited()
            },
            "manager.step_budget_particle_substeps",
        ),
        (
            StepBudget {
                max_lag_frames: 0,
                ..StepBudget::unlimited()
            },
            "manager.step_max_lag_frames",
        ),
    ] {
        let e = TerrainManager::new(settings(budget, 1), vec![CpuBackend::new()]).unwrap_err();
        assert!(
            matches!(e, ManagerError::InvalidSetting { field: f, .. } if f == field),
            "{e}"
        );
    }
}
