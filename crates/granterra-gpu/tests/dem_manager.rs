//! `GpuBackend` under the terrain manager: one small patch through the whole lifecycle (lease,
//! staged upload, settle, fade-in, active, rest, revert) on the GPU, against the same cycle on
//! the CPU backend: the same transitions, and reverted heightfields that agree with each other
//! and with the terrain before the lease.
//!
//! Skips with a notice without an adapter, fails then under `GRANTERRA_REQUIRE_GPU=1`.

use granterra_core::granular::{CpuBackend, GranularBackend};
use granterra_core::heightfield::{Heightfield, Rect};
use granterra_core::manager::*;
use granterra_gpu::context::gpu_test_context;
use granterra_gpu::dem::GpuBackend;

const SURFACE: f32 = 3.0;
const S: f32 = 0.25;
const DT: f64 = 0.02;
const CENTRE: [f32; 2] = [4.0, 4.0];

/// A gently rolling 8 m terrain (so a revert has something to get wrong).
fn rolling() -> Heightfield {
    let n = 17;
    let mut d = Vec::with_capacity(n * n);
    for z in 0..n {
        for x in 0..n {
            d.push(SURFACE + 0.1 * (x as f32 * 0.7).sin() + 0.07 * (z as f32 * 0.45).cos());
        }
    }
    Heightfield::from_vec(n, n, 0.5, d).unwrap()
}

/// A 3 m patch, half a metre deep, of quarter-metre granules (604 particles with the frozen
/// ring); a 1 KiB staging budget so the upload takes several frames; a loose rest criterion so
/// the cycle is short (lavapipe's cost is per dispatch: each stepping frame is about a hundred
/// substeps of a dozen dispatches), and the revert a second after the lease.
fn settings() -> ManagerSettings {
    ManagerSettings {
        pool: PoolSettings {
            size: 1,
            patch_size_m: 3.0,
            patch_depth_m: 0.5,
            particle_scale_m: S,
            grid_height_m: 2.0,
            ..Default::default()
        },
        conversion: ConversionSettings {
            settle_frames: 5,
            fade_in_s: 0.06,
            upload_budget_bytes_per_frame: 1024,
            ..Default::default()
        },
        step: StepSettings {
            rest_speed: Some(0.4),
            rest_time_s: Some(0.06),
            ..Default::default()
        },
        revert: RevertSettings {
            after_s: 1.0,
            resolution: [64, 64],
            ..Default::default()
        },
        ..Default::default()
    }
}

/// What one cycle did.
struct Cycle {
    transitions: Vec<(PatchState, PatchState, Reason)>,
    staging_frames: usize,
    particles: usize,
    leased: Rect,
    hf: Heightfield,
    frames: usize,
}

/// Leases a patch at `CENTRE` and steps until it has been reverted (at most 600 frames).
fn cycle<B: GranularBackend>(backend: B, hf0: &Heightfield) -> Cycle {
    let mut m = TerrainManager::new(settings(), vec![backend]).unwrap();
    let mut hf = hf0.clone();
    let mut now = 0.0;
    let t0 = std::time::Instant::now();
    let id = m.request_patch(CENTRE, now).unwrap();
    let mut events = Vec::new();
    let (mut staging_frames, mut particles, mut leased, mut frames) = (0, 0, None, 0);
    while m.patch(id).is_some() {
        assert!(
            frames < 600,
            "not reverted after 600 frames: {:?}",
            m.patch(id)
        );
        let info = m.patch(id).unwrap();
        if info.state == PatchState::Staging {
            staging_frames += 1;
        }
        particles = particles.max(info.particles);
        leased = leased.or(info.leased);
        if info.state == PatchState::AtRest {
            assert_eq!(
                hf.data(),
                hf0.data(),
                "nothing is written before the revert"
            );
        }
        now += DT;
        let r = m.update(&mut hf, now, DT);
        assert!(r.aborted.is_empty(), "aborted: {:?}", r.aborted);
        events.extend(m.events_drain());
        frames += 1;
    }
    assert_eq!(m.free_slots(), 1, "the backend is back in the pool");
    let transitions: Vec<(PatchState, PatchState, Reason)> = events
        .iter()
        .filter(|e| e.patch == Some(id) && e.kind == EventKind::Transition)
        .map(|e| (e.from.unwrap(), e.to.unwrap(), e.reason))
        .collect();
    eprintln!(
        "cycle: {frames} frames ({staging_frames} staging), {particles} particles, {:.1} s; {:?}",
        t0.elapsed().as_secs_f64(),
        transitions
            .iter()
            .map(|t| (t.1, entered_at(&events, id, t.1)))
            .collect::<Vec<_>>()
    );
    Cycle {
        transitions,
        staging_frames,
        particles,
        leased: leased.expect("the patch leased terrain"),
        hf,
        frames,
    }
}

/// Time (s) at which `id` entered `state`.
fn entered_at(events: &[ManagerEvent], id: PatchId, state: PatchState) -> f64 {
    events
        .iter()
        .find(|e| e.patch == Some(id) && e.kind == EventKind::Transition && e.to == Some(state))
        .map_or(f64::NAN, |e| e.time_s)
}

/// RMS and mean of `b - a` over `r`, metres.
fn diff_over(a: &Heightfield, b: &Heightfield, r: Rect) -> (f64, f64) {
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
fn a_patch_cycles_through_the_manager_on_the_gpu_as_on_the_cpu() {
    let Some(ctx) = gpu_test_context("a_patch_cycles_through_the_manager_on_the_gpu_as_on_the_cpu")
    else {
        return;
    };
    let hf0 = rolling();
    let cpu = cycle(CpuBackend::new(), &hf0);
    let gpu = cycle(GpuBackend::new(&ctx).unwrap(), &hf0);

    let expected = vec![
        (PatchState::Free, PatchState::Staging, Reason::Requested),
        (PatchState::Staging, PatchState::Settling, Reason::Uploaded),
        (PatchState::Settling, PatchState::FadingIn, Reason::Settled),
        (PatchState::FadingIn, PatchState::Active, Reason::FadedIn),
        (PatchState::Active, PatchState::AtRest, Reason::CameToRest),
        (PatchState::AtRest, PatchState::Reverting, Reason::Idle),
        (PatchState::Reverting, PatchState::Free, Reason::Reverted),
    ];
    assert_eq!(cpu.transitions, expected, "cpu");
    assert_eq!(gpu.transitions, expected, "gpu");
    assert!(
        gpu.staging_frames > 1,
        "the upload is staged over {} frames",
        gpu.staging_frames
    );
    assert_eq!(gpu.staging_frames, cpu.staging_frames);
    assert_eq!(gpu.particles, cpu.particles);
    assert!(gpu.particles > 200, "{} particles", gpu.particles);
    assert_eq!(gpu.leased, cpu.leased);

    let (rms_c, mean_c) = diff_over(&hf0, &cpu.hf, cpu.leased);
    let (rms_g, mean_g) = diff_over(&hf0, &gpu.hf, gpu.leased);
    let (rms_cg, mean_cg) = diff_over(&cpu.hf, &gpu.hf, gpu.leased);
    let s = f64::from(S);
    println!(
        "reverted vs before: cpu rms {rms_c:.4} m mean {mean_c:+.4} m ({} frames); gpu rms \
         {rms_g:.4} m mean {mean_g:+.4} m ({} frames); gpu vs cpu rms {rms_cg:.2e} m mean \
         {mean_cg:+.2e} m",
        cpu.frames, gpu.frames
    );
    // The round trip of a small patch on rolling terrain, reverted as soon as the loose rest
    // rule allows (measured 0.39 / +0.25 diameters on both backends with the sand preset,
    // 0.26 / +0.15 with the former one: the conversion's error on a bed 12 diameters wide,
    // not the stepper's).
    assert!(rms_g < 0.5 * s && mean_g.abs() < 0.35 * s, "gpu round trip");
    assert!(
        (rms_g - rms_c).abs() < 0.02 * s,
        "the same round trip as the cpu's"
    );
    // The two reverted fields agree (measured on lavapipe: below 1e-4 m).
    assert!(rms_cg < 0.05 * s, "gpu vs cpu rms {rms_cg} m");
    assert!(mean_cg.abs() < 0.02 * s, "gpu vs cpu mean {mean_cg} m");
    // Outside the lease both left the terrain alone, bit for bit.
    let l = gpu.leased;
    for z in 0..hf0.depth() {
        for x in 0..hf0.width() {
            if !(x >= l.x0 && x < l.x1() && z >= l.z0 && z < l.z1()) {
                assert_eq!(
                    gpu.hf.get(x, z).to_bits(),
                    hf0.get(x, z).to_bits(),
                    "({x}, {z})"
                );
            }
        }
    }
}
