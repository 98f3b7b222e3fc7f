//! Whole runs of the GPU stepper against the CPU stepper, the pool, the backend trait, and bad
//! input (capacities over the adapter's limits, a lost device). Skips with a notice without an
//! adapter, fails then under `GRANTERRA_REQUIRE_GPU=1`.

use glam::Vec3;
use granterra_core::granular::Bedrock;
use granterra_core::granular::GranularError;
use granterra_core::granular::backend::{
    BodyInit, BodyState, CpuBackend, GranularBackend, UploadChunk,
};
use granterra_core::granular::lab::SplitMix64;
use granterra_core::granular::lab::{BlockSpec, Ground, LabSim};
use granterra_core::granular::material::MaterialSpec;
use granterra_gpu::context::gpu_test_context;
use granterra_gpu::dem::bench::lab_chunk;
use granterra_gpu::dem::{DemError, GpuBackend, GpuDemPool, GpuDemSim};

fn lab_box(granules_side: f32, layers: f32, seed: u64) -> LabSim {
    let s = 0.05;
    let w = granules_side * 2.0 * s + 1.24 * s;
    let h = layers * 2.0 * s + 1.24 * s;
    let block = BlockSpec::Box {
        min: [0.0, 0.0, 0.0],
        max: [w, h, w],
        particle_scale_m: s,
        base_y_m: None,
    };
    let ground = Ground::flat(0.0, [0.0, 0.0], [w, w]).with_walls(true);
    LabSim::new(&[block], &MaterialSpec::default(), ground, seed).expect("lab")
}

/// A tall cylinder of granules on a wide floor without walls: it collapses into a heap.
fn lab_column(seed: u64) -> LabSim {
    let s = 0.05;
    let block = BlockSpec::Cylinder {
        center: [1.2, 1.2],
        radius_m: 0.6,
        height_m: 1.0,
        particle_scale_m: s,
        base_y_m: None,
    };
    let ground = Ground::flat(0.0, [0.0, 0.0], [2.4, 2.4]);
    LabSim::new(&[block], &MaterialSpec::default(), ground, seed).expect("lab")
}

fn gpu_sim_of(ctx: &granterra_gpu::GpuContext, lab: &LabSim) -> GpuDemSim {
    let mut sim = GpuDemSim::new(ctx, lab.sim().config()).expect("gpu sim");
    sim.upload(&lab_chunk(lab)).expect("upload");
    sim
}

/// A bed of granules thrown at each other on a floor raised to touch the lowest particles, so
/// floor and granule contacts start within the 200 substeps (a lattice bed would still be falling).
#[test]
fn two_hundred_substeps_of_a_small_bed_follow_the_cpu() {
    let Some(ctx) = gpu_test_context("two_hundred_substeps_of_a_small_bed_follow_the_cpu") else {
        return;
    };
    let lab = lab_box(8.0, 5.0, 3);
    let mut config = lab.sim().config().clone();
    let lowest = lab
        .sim()
        .state()
        .particles
        .position
        .iter()
        .map(|p| p.y)
        .fold(f32::INFINITY, f32::min);
    config.bedrock = Bedrock::Flat {
        height: lowest - 0.45,
    };
    let mut rng = SplitMix64::new(77);
    let mut chunk = lab_chunk(&lab);
    for b in &mut chunk.bodies {
        if let BodyInit::Granule { velocity, .. } = b {
            *velocity = Vec3::new(
                rng.next_f32() - 0.5,
                rng.next_f32() - 0.5,
                rng.next_f32() - 0.5,
            ) * 60.0;
        }
    }
    let n = chunk.bodies.len();
    assert!((200..=400).contains(&n), "{n} granules");
    let mut cpu = CpuBackend::new();
    cpu.allocate(config.clone()).unwrap();
    cpu.upload(&chunk).unwrap();
    let mut gpu = GpuDemSim::new(&ctx, &config).expect("gpu sim");
    gpu.upload(&chunk).unwrap();
    let cpu_sim = cpu.sim().expect("allocated");
    assert_eq!(gpu.substeps_per_frame(), cpu_sim.substeps_per_frame());
    assert_eq!(gpu.contact_params(), cpu_sim.contact_params());
    let mut cpu_sim = cpu_sim.clone();
    let mut contacts = Vec::new();
    for _ in 0..200 {
        contacts.push(cpu_sim.substep().expect("cpu substep").contacts);
    }
    gpu.step_substeps(200).unwrap();
    let mut bodies: Vec<BodyState> = Vec::new();
    gpu.read_bodies(&mut bodies).unwrap();
    let cb = &cpu_sim.state().bodies;
    let (mut worst, mut worst_v, mut travelled) = (0.0f32, 0.0f32, 0.0f32);
    for (k, b) in bodies.iter().enumerate() {
        worst = worst.max((Vec3::from(b.position) - cb.position[k]).length());
        worst_v = worst_v.max((Vec3::from(b.velocity) - cb.velocity[k]).length());
        if let BodyInit::Granule { position, .. } = &chunk.bodies[k] {
            travelled = travelled.max((cb.position[k] - *position).length());
        }
    }
    eprintln!(
        "200 substeps: {n} granules, contacts first {} last {}, max travel {travelled} diameters, \
         max |dx| = {worst:e} diameters, max |dv| = {worst_v:e}",
        contacts[0], contacts[199]
    );
    assert!(
        contacts[0] > 0 && contacts[199] > contacts[0],
        "contacts {} then {}",
        contacts[0],
        contacts[199]
    );
    assert!(travelled > 0.3);
    assert!(
        worst < 1e-3,
        "positions differ by {worst} diameters after 200 substeps"
    );
}

/// The frame at which a kinetic energy series falls under half its peak.
fn quarter_of(k: &[f64]) -> Option<usize> {
    let (ip, p) = k
        .iter()
        .enumerate()
        .fold((0, 0.0), |a, (i, &v)| if v > a.1 { (i, v) } else { a });
    k.iter().skip(ip).position(|&v| v < 0.5 * p).map(|i| i + ip)
}

#[test]
fn collapsing_column_statistics_match_the_cpu() {
    let Some(ctx) = gpu_test_context("collapsing_column_statistics_match_the_cpu") else {
        return;
    };
    let mut lab = lab_column(7);
    let n = lab.sim().state().bodies.len();
    assert!((700..=2000).contains(&n), "{n} granules");
    let mut gpu = gpu_sim_of(&ctx, &lab);
    let frames: usize = std::env::var("DEM_COLUMN_FRAMES")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(30);
    let (mut ke_cpu, mut ke_gpu) = (Vec::new(), Vec::new());
    for _ in 0..frames {
        ke_cpu.push(lab.step_frame().expect("cpu frame").kinetic_energy);
        gpu.step_frame().expect("gpu frame");
        ke_gpu.push(gpu.sync().expect("sync").kinetic_energy);
    }
    let height = |ys: &mut Vec<f32>| {
        ys.sort_by(f32::total_cmp);
        ys[ys.len() * 95 / 100]
    };
    let mut cpu_y: Vec<f32> = lab
        .sim()
        .state()
        .particles
        .position
        .iter()
        .map(|p| p.y)
        .collect();
    let mut pos = Vec::new();
    gpu.read_positions(&mut pos).unwrap();
    let mut gpu_y: Vec<f32> = pos.iter().map(|p| p[1]).collect();
    let mean = |ys: &[f32]| ys.iter().map(|&y| y as f64).sum::<f64>() / ys.len() as f64;
    let (mc, mg) = (mean(&cpu_y), mean(&gpu_y));
    let (hc, hg) = (height(&mut cpu_y), height(&mut gpu_y));
    eprintln!(
        "mean height cpu {mc} gpu {mg}; half-decay frame cpu {:?} gpu {:?}",
        quarter_of(&ke_cpu),
        quarter_of(&ke_gpu)
    );
    let start_h = lab_column(7)
        .sim()
        .state()
        .particles
        .position
        .iter()
        .map(|p| p.y)
        .fold(0.0f32, f32::max);
    let peak = |k: &[f64]| k.iter().copied().fold(0.0f64, f64::max);
    let integral = |k: &[f64]| k.iter().sum::<f64>();
    eprintln!(
        "column of {n} granules, {frames} frames: 95th-percentile height cpu {hc} gpu {hg} (start top {start_h}); \
         peak KE cpu {} gpu {}; KE integral cpu {} gpu {}; final KE cpu {} gpu {}",
        peak(&ke_cpu),
        peak(&ke_gpu),
        integral(&ke_cpu),
        integral(&ke_gpu),
        ke_cpu[frames - 1],
        ke_gpu[frames - 1]
    );
    assert!(
        hc < 0.9 * start_h,
        "the column collapsed ({hc} of {start_h})"
    );
    let rel = |a: f64, b: f64| (a - b).abs() / a.abs().max(b.abs());
    // Height: the mean particle height (the heap's centre of mass, robust to single granules);
    // the 95th percentile is printed above.
    assert!(rel(mc, mg) < 0.02, "final mean height: cpu {mc}, gpu {mg}");
    assert!(
        rel(peak(&ke_cpu), peak(&ke_gpu)) < 0.02,
        "peak kinetic energy"
    );
    assert!(
        rel(integral(&ke_cpu), integral(&ke_gpu)) < 0.02,
        "kinetic energy integral"
    );
    // Decay: the frame at which the energy falls under half its peak, within a frame.
    let (qc, qg) = (quarter_of(&ke_cpu), quarter_of(&ke_gpu));
    assert!(
        qc.is_some() && qg.is_some(),
        "the energy decays within the run"
    );
    assert!(
        qc.zip(qg).is_some_and(|(a, b)| a.abs_diff(b) <= 1),
        "frame of the kinetic energy decay to half its peak: cpu {qc:?}, gpu {qg:?}"
    );
}

#[test]
fn a_pool_steps_its_sims_in_one_submission_like_single_sims() {
    let Some(ctx) = gpu_test_context("a_pool_steps_its_sims_in_one_submission_like_single_sims")
    else {
        return;
    };
    let labs: Vec<LabSim> = (0..3).map(|k| lab_box(3.0, 2.0, 10 + k)).collect();
    let config = labs[0].sim().config().clone();
    let mut pool = GpuDemPool::new(&ctx, 3, &config).unwrap();
    assert_eq!(pool.len(), 3);
    let mut singles = Vec::new();
    for lab in &labs {
        let k = pool.acquire().expect("a free sim");
        pool.sim_mut(k).unwrap().upload(&lab_chunk(lab)).unwrap();
        singles.push(gpu_sim_of(&ctx, lab));
    }
    assert_eq!(pool.acquire(), None, "a full pool says so");
    for _ in 0..3 {
        let results = pool.step_frame().unwrap();
        assert_eq!(results.len(), 3);
        for (_, r) in results {
            r.unwrap();
        }
        for s in &mut singles {
            s.step_frame().unwrap();
        }
    }
    for (k, s) in singles.iter_mut().enumerate() {
        let (mut a, mut b) = (Vec::new(), Vec::new());
        pool.sim(k).unwrap().read_positions(&mut a).unwrap();
        s.read_positions(&mut b).unwrap();
        assert_eq!(a, b, "sim {k} of the pool and its single twin");
        let stats = pool.sim_mut(k).unwrap().sync().unwrap();
        assert!(stats.kinetic_energy > 0.0);
    }
    // Release empties a sim in place; it can take a new patch.
    let bytes = pool.sim(1).unwrap().gpu_bytes();
    pool.release(1).unwrap();
    assert_eq!(pool.active_count(), 2);
    assert_eq!(pool.sim(1).unwrap().particles(), 0);
    assert_eq!(pool.acquire(), Some(1));
    pool.sim_mut(1)
        .unwrap()
        .upload(&lab_chunk(&labs[2]))
        .unwrap();
    assert_eq!(pool.sim(1).unwrap().gpu_bytes(), bytes);
    pool.step_frame().unwrap();
    let (mut a, mut b) = (Vec::new(), Vec::new());
    pool.sim(1).unwrap().read_positions(&mut a).unwrap();
    let mut fresh = gpu_sim_of(&ctx, &labs[2]);
    fresh.step_frame().unwrap();
    fresh.read_positions(&mut b).unwrap();
    assert_eq!(a, b, "a released and re-used sim steps like a fresh one");
}

#[test]
fn the_backend_trait_runs_on_the_gpu_and_a_bed_comes_to_rest() {
    let Some(ctx) = gpu_test_context("the_backend_trait_runs_on_the_gpu_and_a_bed_comes_to_rest")
    else {
        return;
    };
    let lab = lab_box(3.0, 2.0, 4);
    let mut be = GpuBackend::new(&ctx).unwrap();
    assert!(matches!(be.step_frame(), Err(GranularError::NotAllocated)));
    be.allocate(lab.sim().config().clone()).unwrap();
    let chunk = lab_chunk(&lab);
    let half = chunk.bodies.len() / 2;
    be.upload(&UploadChunk {
        bodies: chunk.bodies[..half].to_vec(),
    })
    .unwrap();
    be.upload(&UploadChunk {
        bodies: chunk.bodies[half..].to_vec(),
    })
    .unwrap();
    let err = be
        .upload(&UploadChunk {
            bodies: chunk.bodies[..1].to_vec(),
        })
        .unwrap_err();
    assert!(
        matches!(err, GranularError::CapacityExceeded { what: "bodies", .. }),
        "{err}"
    );
    let st = be.stats();
    assert_eq!(st.particles, 4 * chunk.bodies.len());
    assert!(st.bytes > 0);
    // A single layer settles within a few seconds; the GPU stops stepping it by itself.
    let mut rested_at = None;
    for f in 0..250 {
        let s = be.step_frame().unwrap();
        if s.at_rest {
            rested_at = Some(f);
            break;
        }
    }
    let rested_at = rested_at.expect("the bed comes to rest");
    let mut before = Vec::new();
    be.read_positions(&mut before).unwrap();
    for _ in 0..3 {
        let s = be.step_frame().unwrap();
        assert!(s.at_rest && s.substeps == 0);
    }
    let mut after = Vec::new();
    be.read_positions(&mut after).unwrap();
    assert_eq!(before, after, "a patch at rest does not move");
    be.wake().unwrap();
    let s = be.step_frame().unwrap();
    assert!(
        !s.at_rest && s.substeps > 0,
        "woken patch steps (rested at frame {rested_at})"
    );
    let mut bodies = Vec::new();
    be.read_bodies(&mut bodies).unwrap();
    assert_eq!(bodies.len(), chunk.bodies.len());
    assert!(
        bodies
            .iter()
            .all(|b| b.position[1] > 0.0 && b.position[1] < 3.0)
    );
}

#[test]
fn capacities_over_the_adapter_limits_are_refused_with_the_limit_named() {
    let Some(ctx) =
        gpu_test_context("capacities_over_the_adapter_limits_are_refused_with_the_limit_named")
    else {
        return;
    };
    let lab = lab_box(2.0, 2.0, 1);
    let pipes = std::sync::Arc::new(granterra_gpu::dem::DemPipelines::new(&ctx).unwrap());
    // WebGPU's default limits (128 MiB bindings, 256 MiB buffers, 65535 workgroups per axis):
    // the spring history (12 slots of 32 bytes per particle) of a million particles does not
    // fit.
    let budget = wgpu::Limits::default();
    let mut config = lab.sim().config().clone();
    config.particle_capacity = 1_000_000;
    config.body_capacity = 250_000;
    match GpuDemSim::with_limits(&ctx, pipes.clone(), &config, &budget) {
        Err(DemError::Limit {
            limit,
            what,
            requested,
            max,
        }) => {
            assert_eq!(limit, "max_storage_buffer_binding_size");
            assert!(what.contains("history"), "{what}");
            assert_eq!(requested, 384_000_000);
            assert_eq!(max, 128 << 20);
        }
        other => panic!("expected a limit error, got {other:?}"),
    }
    // A tiny workgroup budget: the per-particle dispatch needs a second dimension, and beyond
    // its square the capacity is refused naming max_compute_workgroups_per_dimension.
    let tight = wgpu::Limits {
        max_compute_workgroups_per_dimension: 8,
        ..wgpu::Limits::default()
    };
    let mut c2 = lab.sim().config().clone();
    c2.particle_capacity = 256 * 8 * 8 + 1;
    c2.body_capacity = 64;
    let e = GpuDemSim::with_limits(&ctx, pipes.clone(), &c2, &tight).unwrap_err();
    assert!(
        e.to_string()
            .contains("max_compute_workgroups_per_dimension"),
        "{e}"
    );
    // Within the square, 2D dispatch runs the same as 1D.
    let lab2 = lab_box(9.0, 9.0, 6);
    let chunk = lab_chunk(&lab2);
    let cells = lab2.sim().grid().cell_count();
    let wide = wgpu::Limits {
        max_compute_workgroups_per_dimension: 24,
        ..wgpu::Limits::default()
    };
    assert!(
        (cells as u32 + 1).div_ceil(256) > 24,
        "the cell stages need 2D dispatch ({cells} cells)"
    );
    let mut a = GpuDemSim::with_limits(&ctx, pipes.clone(), lab2.sim().config(), &wide).unwrap();
    let mut b = GpuDemSim::with_pipelines(&ctx, pipes.clone(), lab2.sim().config()).unwrap();
    a.upload(&chunk).unwrap();
    b.upload(&chunk).unwrap();
    a.step_substeps(20).unwrap();
    b.step_substeps(20).unwrap();
    let (mut pa, mut pb) = (Vec::new(), Vec::new());
    a.read_positions(&mut pa).unwrap();
    b.read_positions(&mut pb).unwrap();
    assert_eq!(pa, pb, "2D and 1D dispatch give the same result");
    // Zero capacity and a NaN bound are refused, naming the field.
    let mut c0 = lab.sim().config().clone();
    c0.particle_capacity = 0;
    let e = GpuDemSim::new(&ctx, &c0).unwrap_err().to_string();
    assert!(e.contains("particles_capacity"), "{e}");
    let mut c1 = lab.sim().config().clone();
    c1.bounds_max.y = f32::NAN;
    let e = GpuDemSim::new(&ctx, &c1).unwrap_err().to_string();
    assert!(e.contains("bounds_max"), "{e}");
}

#[test]
fn a_lost_device_is_an_error_not_a_panic() {
    let Some(ctx) = gpu_test_context("a_lost_device_is_an_error_not_a_panic") else {
        return;
    };
    let lab = lab_box(2.0, 2.0, 2);
    let mut sim = gpu_sim_of(&ctx, &lab);
    sim.step_frame().unwrap();
    ctx.device.destroy();
    let mut failed = false;
    for _ in 0..3 {
        if let Err(e) = sim.step_frame() {
            eprintln!("after destroy: {e}");
            failed = true;
            break;
        }
    }
    let _ = ctx.device.poll(wgpu::PollType::Poll);
    if !failed {
        failed = sim.sync().is_err();
    }
    assert!(failed, "stepping on a destroyed device reports an error");
}

#[test]
fn the_gpu_bench_reports_the_cpu_bench_fields_and_the_adapter() {
    let Some(ctx) = gpu_test_context("the_gpu_bench_reports_the_cpu_bench_fields_and_the_adapter")
    else {
        return;
    };
    let opts = granterra_core::granular::bench::DemBenchOptions {
        granules: 40,
        steps: 30,
        threads: 0,
        ..Default::default()
    };
    let r = granterra_gpu::dem::bench::run(&ctx, &opts).unwrap();
    assert_eq!(r.adapter, ctx.adapter_name());
    assert_eq!(r.report.particles, 4 * r.report.granules);
    assert!(r.report.granules >= 20, "{} granules", r.report.granules);
    assert_eq!(r.report.steps, 30);
    assert!(r.report.wall_s > 0.0 && r.report.particle_steps_per_s > 0.0);
    assert!(r.report.contacts > 0, "the settled bed has contacts");
    assert!(r.report.bytes_per_particle > 100.0);
    let bad = granterra_core::granular::bench::DemBenchOptions { steps: 0, ..opts };
    let e = granterra_gpu::dem::bench::run(&ctx, &bad)
        .unwrap_err()
        .to_string();
    assert!(e.contains("steps"), "{e}");
}

/// A body whose state turns non-finite stops the patch on the GPU; the CPU side reports the
/// body once the frame's statistics arrive, and every later call says the sim is faulted.
#[test]
fn a_non_finite_body_faults_the_patch() {
    let Some(ctx) = gpu_test_context("a_non_finite_body_faults_the_patch") else {
        return;
    };
    let lab = lab_box(2.0, 2.0, 5);
    let mut sim = gpu_sim_of(&ctx, &lab);
    sim.step_frame().unwrap();
    let mut d: Vec<granterra_gpu::dem::layout::BodyDyn> = sim
        .read_buffer(granterra_gpu::dem::DemBuffer::BodyDyn)
        .unwrap();
    d[2].momentum[1] = f32::NAN;
    sim.write_buffer(granterra_gpu::dem::DemBuffer::BodyDyn, &d)
        .unwrap();
    let mut found = None;
    for _ in 0..6 {
        match sim.step_frame() {
            Ok(_) => {}
            Err(e) => {
                found = Some(e);
                break;
            }
        }
    }
    if found.is_none() {
        found = sim.sync().err();
    }
    match found {
        Some(DemError::Granular(GranularError::NonFinite { body, .. })) => assert_eq!(body, 2),
        other => panic!("expected a NonFinite fault, got {other:?}"),
    }
    assert!(matches!(
        sim.step_frame(),
        Err(DemError::Granular(GranularError::Faulted(_)))
    ));
    assert!(sim.fault().is_some());
}

/// GPU memory of the CPU benchmark's default bed (5,832 granules asked): the accounting by
/// part, and state + grid per particle as docs/dem-gpu.md states it.
#[test]
fn gpu_bytes_of_the_default_bench_bed() {
    let Some(ctx) = gpu_test_context("gpu_bytes_of_the_default_bench_bed") else {
        return;
    };
    let lab = granterra_gpu::dem::bench::bench_bed(5_832).unwrap();
    let mut sim = GpuDemSim::new(&ctx, lab.sim().config()).unwrap();
    sim.upload(&lab_chunk(&lab)).unwrap();
    let b = sim.gpu_bytes();
    let np = sim.particle_capacity() as u64;
    let cells = sim.grid().cell_count() as u64;
    eprintln!(
        "bench bed: {} particles, {cells} cells; bytes {b:?}; state+grid {:.1} B/particle, \
         total {:.1} B/particle",
        np,
        sim.bytes_per_particle_state_grid(),
        b.total() as f64 / np as f64
    );
    // Static data and positions (16 + 16) and forces (32); no per-particle velocities.
    assert!(b.particle_state >= np * 64 && b.particle_state <= np * 64 + 256);
    assert_eq!(b.particle_grid, np * 32);
    assert_eq!(
        b.history,
        np * 384,
        "sand uses the spring model: 12 slots of 32 bytes"
    );
    assert!(b.cells >= (cells + 1) * 4);
    let per = sim.bytes_per_particle_state_grid();
    assert!(
        per > 96.0 && per < 96.0 + 4.0 * cells as f64 / np as f64 + 1.0,
        "{per}"
    );
}

/// The settling drag on both backends: a thrown bed stepped through the drag's hold and
/// release in whole frames (the drag's clock), granules damped alike, positions within the
/// twins' tolerance.
#[test]
fn the_settling_drag_damps_granules_as_the_cpu_does() {
    let Some(ctx) = gpu_test_context("the_settling_drag_damps_granules_as_the_cpu_does") else {
        return;
    };
    use granterra_core::granular::material::SettlingDrag;
    let lab = lab_box(6.0, 3.0, 5);
    let mut config = lab.sim().config().clone();
    config.material.settling = SettlingDrag {
        rate: 3.0,
        hold_frames: 2,
        release_frames: 2,
    };
    let mut rng = SplitMix64::new(91);
    let mut chunk = lab_chunk(&lab);
    for b in &mut chunk.bodies {
        if let BodyInit::Granule { velocity, .. } = b {
            *velocity = Vec3::new(
                rng.next_f32() - 0.5,
                rng.next_f32() - 0.5,
                rng.next_f32() - 0.5,
            ) * 30.0;
        }
    }
    let run_cpu = |config: &granterra_core::granular::SimConfig, frames: usize| {
        let mut cpu = CpuBackend::new();
        cpu.allocate(config.clone()).unwrap();
        cpu.upload(&chunk).unwrap();
        for _ in 0..frames {
            cpu.step_frame().unwrap();
        }
        cpu.sim().expect("allocated").clone()
    };
    let frames = 5; // two held, two released over, one free
    let cpu = run_cpu(&config, frames);
    let mut plain_config = config.clone();
    plain_config.material.settling = SettlingDrag::OFF;
    let plain = run_cpu(&plain_config, frames);
    let mut gpu = GpuDemSim::new(&ctx, &config).expect("gpu sim");
    gpu.upload(&chunk).unwrap();
    for _ in 0..frames {
        gpu.step_frame().unwrap();
    }
    gpu.sync().unwrap();
    let mut bodies: Vec<BodyState> = Vec::new();
    gpu.read_bodies(&mut bodies).unwrap();
    let cb = &cpu.state().bodies;
    let (mut worst, mut worst_v) = (0.0f32, 0.0f32);
    for (k, b) in bodies.iter().enumerate() {
        worst = worst.max((Vec3::from(b.position) - cb.position[k]).length());
        worst_v = worst_v.max((Vec3::from(b.velocity) - cb.velocity[k]).length());
    }
    let ke = |s: &granterra_core::granular::GranularSim| s.energy().kinetic;
    eprintln!(
        "settling drag, {} granules, {frames} frames: max |dx| {worst:e}, max |dv| {worst_v:e}; \
         kinetic energy damped {} undamped {}",
        chunk.bodies.len(),
        ke(&cpu),
        ke(&plain)
    );
    assert!(
        ke(&cpu) < 0.5 * ke(&plain),
        "the drag damps: {} vs {}",
        ke(&cpu),
        ke(&plain)
    );
    assert!(worst < 1e-3, "positions differ by {worst} diameters");
}

/// Removing bodies from a running GPU patch (an object leaving it, and a granule in the middle
/// of the body list) leaves the same simulation as the CPU stepper's removal: the counts
/// match, and the bodies left follow the CPU's for 100 more substeps, contact histories
/// with the removed particles dropped and the later ones renumbered.
#[test]
fn removing_bodies_on_the_gpu_follows_the_cpu() {
    let Some(ctx) = gpu_test_context("removing_bodies_on_the_gpu_follows_the_cpu") else {
        return;
    };
    let mut lab = lab_box(6.0, 3.0, 5);
    // A settled bed (fresh lattice beds still fall), so the cube lands on it at once.
    for _ in 0..40 {
        lab.step_frame().expect("settling");
    }
    let mut config = lab.sim().config().clone();
    config.bounds_max.y += 4.0;
    config.body_capacity += 1;
    config.particle_capacity += 8;
    let top = lab
        .sim()
        .state()
        .particles
        .position
        .iter()
        .map(|p| p.y)
        .fold(f32::NEG_INFINITY, f32::max);
    let mut chunk = lab_chunk(&lab);
    // A cube of 8 particles resting its lower face just above the bed's top, moving down.
    let offsets: Vec<Vec3> = (0..8)
        .map(|i| {
            Vec3::new(
                (i & 1) as f32 - 0.5,
                ((i >> 1) & 1) as f32 - 0.5,
                ((i >> 2) & 1) as f32 - 0.5,
            )
        })
        .collect();
    let c = (config.bounds_min + config.bounds_max) * 0.5;
    chunk.bodies.push(BodyInit::Object {
        offsets,
        mass: 8.0,
        inertia: glam::Mat3::from_diagonal(Vec3::splat(4.0)),
        position: Vec3::new(c.x, top + 1.6, c.z),
        orientation: glam::Quat::IDENTITY,
        velocity_m_s: Vec3::new(0.0, -0.5, 0.0),
        angular_velocity: Vec3::ZERO,
    });
    let n = chunk.bodies.len();
    let mut cpu = CpuBackend::new();
    cpu.allocate(config.clone()).unwrap();
    cpu.upload(&chunk).unwrap();
    let mut cpu_sim = cpu.sim().expect("allocated").clone();
    let mut gpu = GpuDemSim::new(&ctx, &config).expect("gpu sim");
    gpu.upload(&chunk).unwrap();
    // Step until the cube has been in contact with the bed for a while (its particles named
    // in the bed's contact histories), then the GPU as many substeps.
    let object_first = cpu_sim.state().bodies.first_particle[n - 1];
    let touching = |sim: &granterra_core::granular::GranularSim| {
        sim.state()
            .particles
            .history
            .partner
            .iter()
            .filter(|&&q| (object_first..object_first + 8).contains(&q))
            .count()
    };
    let (mut steps, mut in_contact) = (0u32, 0u32);
    while in_contact < 20 && steps < 3000 {
        cpu_sim.substep().expect("cpu substep");
        steps += 1;
        in_contact = if touching(&cpu_sim) > 0 {
            in_contact + 1
        } else {
            0
        };
    }
    assert_eq!(
        in_contact, 20,
        "the cube never rested on the bed in {steps} substeps"
    );
    gpu.step_substeps(steps).unwrap();
    for body in [(n - 1) as u32, 7] {
        let a = cpu_sim.remove_body(body).expect("cpu removal");
        let b = gpu.remove_body(body).expect("gpu removal");
        assert_eq!(a, b, "removed particles of body {body}");
    }
    assert_eq!(gpu.bodies(), n - 2);
    assert_eq!(gpu.particles(), cpu_sim.state().particles.len());
    for _ in 0..100 {
        cpu_sim.substep().expect("cpu substep");
    }
    gpu.step_substeps(100).unwrap();
    let mut bodies: Vec<BodyState> = Vec::new();
    gpu.read_bodies(&mut bodies).unwrap();
    let cb = &cpu_sim.state().bodies;
    assert_eq!(bodies.len(), cb.len());
    let worst = bodies
        .iter()
        .enumerate()
        .map(|(k, b)| (Vec3::from(b.position) - cb.position[k]).length())
        .fold(0.0f32, f32::max);
    eprintln!("after removing two bodies: max |dx| = {worst:e} diameters");
    assert!(worst < 1e-3, "positions differ by {worst} diameters");
}

/// The bedrock contact has its own friction and rolling resistance (rough bedrock under a
/// low-friction material): a bed thrown along the floor follows the CPU for 200 substeps with
/// both shear models, and the bedrock's coefficients change the run by far more than the two
/// backends differ.
#[test]
fn bedrock_friction_apart_from_the_particles_follows_the_cpu() {
    let Some(ctx) = gpu_test_context("bedrock_friction_apart_from_the_particles_follows_the_cpu")
    else {
        return;
    };
    use granterra_core::granular::ShearModel;
    let lab = lab_box(6.0, 3.0, 9);
    let lowest = lab
        .sim()
        .state()
        .particles
        .position
        .iter()
        .map(|p| p.y)
        .fold(f32::INFINITY, f32::min);
    let mut rng = SplitMix64::new(41);
    let mut chunk = lab_chunk(&lab);
    for b in &mut chunk.bodies {
        if let BodyInit::Granule { velocity, .. } = b {
            // Mostly along the floor, so the bottom layer slides and rolls on the bedrock.
            *velocity = Vec3::new(
                30.0 + 20.0 * (rng.next_f32() - 0.5),
                -10.0 * rng.next_f32(),
                20.0 * (rng.next_f32() - 0.5),
            );
        }
    }
    for shear in [ShearModel::Spring, ShearModel::Bell] {
        let mut config = lab.sim().config().clone();
        config.bedrock = Bedrock::Flat {
            height: lowest - 0.45,
        };
        let m = &mut config.material;
        m.shear_model = shear;
        (m.friction, m.rolling_friction) = (0.25, 0.1);
        (m.bedrock_friction, m.bedrock_rolling_friction) = (1.0, 0.3);
        let run_cpu = |config: &granterra_core::granular::SimConfig| {
            let mut cpu = CpuBackend::new();
            cpu.allocate(config.clone()).unwrap();
            cpu.upload(&chunk).unwrap();
            let mut sim = cpu.sim().expect("allocated").clone();
            for _ in 0..200 {
                sim.substep().expect("cpu substep");
            }
            sim
        };
        let cpu = run_cpu(&config);
        let mut smooth = config.clone();
        (
            smooth.material.bedrock_friction,
            smooth.material.bedrock_rolling_friction,
        ) = (0.25, 0.1);
        let smooth = run_cpu(&smooth);
        let mut gpu = GpuDemSim::new(&ctx, &config).expect("gpu sim");
        gpu.upload(&chunk).unwrap();
        assert_eq!(gpu.contact_params(), cpu.contact_params());
        assert_eq!(
            (
                gpu.contact_params().mu_bed,
                gpu.contact_params().mu_roll_bed
            ),
            (1.0, 0.3)
        );
        gpu.step_substeps(200).unwrap();
        let mut bodies: Vec<BodyState> = Vec::new();
        gpu.read_bodies(&mut bodies).unwrap();
        let (cb, sb) = (&cpu.state().bodies, &smooth.state().bodies);
        let (mut worst, mut effect) = (0.0f32, 0.0f32);
        for (k, b) in bodies.iter().enumerate() {
            worst = worst.max((Vec3::from(b.position) - cb.position[k]).length());
            effect = effect.max((sb.position[k] - cb.position[k]).length());
        }
        eprintln!(
            "{shear:?}: {} granules, 200 substeps: GPU vs CPU max |dx| {worst:e} d; rough vs \
             smooth bedrock (CPU) max |dx| {effect:e} d",
            chunk.bodies.len()
        );
        assert!(
            worst < 1e-3,
            "{shear:?}: positions differ by {worst} diameters"
        );
        assert!(
            effect > 1e-2 && effect > 10.0 * worst,
            "{shear:?}: the bedrock's friction moves the bed by only {effect} diameters"
        );
    }
}
