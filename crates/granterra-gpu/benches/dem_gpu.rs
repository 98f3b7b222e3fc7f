//! GPU DEM benchmarks, grouped by what they measure (one shared device):
//! - `dem_gpu/substeps`: one frame's worth of substeps of a settled bed, waited for;
//! - `dem_gpu/frame`: one frame (substeps + rest detection + statistics copy), waited for;
//! - `dem_gpu/pool_frame`: one submission stepping a pool of four beds.
//!
//! Without an adapter the benchmarks print a notice and do nothing.

#![expect(
    missing_docs,
    reason = "criterion_group! generates an undocumented function"
)]

use criterion::{Criterion, criterion_group, criterion_main};
use granterra_gpu::context::gpu_test_context;
use granterra_gpu::dem::bench::{bench_bed, lab_chunk};
use granterra_gpu::dem::{GpuDemPool, GpuDemSim};

fn dem_gpu(c: &mut Criterion) {
    let Some(ctx) = gpu_test_context("dem_gpu bench") else {
        return;
    };
    let granules: usize = std::env::var("GRANTERRA_BENCH_GRANULES")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(2_000);
    let lab = bench_bed(granules).expect("bed");
    let chunk = lab_chunk(&lab);
    let mut sim = GpuDemSim::new(&ctx, lab.sim().config()).expect("sim");
    sim.upload(&chunk).expect("upload");
    for _ in 0..10 {
        sim.step_frame().expect("settle");
    }
    sim.sync().expect("sync");
    let sub = sim.substeps_per_frame();
    let mut g = c.benchmark_group("dem_gpu");
    g.sample_size(10);
    g.bench_function(
        format!("substeps/{} particles x {sub}", sim.particles()),
        |b| {
            b.iter(|| {
                sim.step_substeps(sub).expect("substeps");
                ctx.wait_idle().expect("wait");
            })
        },
    );
    g.bench_function(format!("frame/{} particles", sim.particles()), |b| {
        b.iter(|| {
            sim.wake().expect("wake");
            sim.step_frame().expect("frame");
            ctx.wait_idle().expect("wait");
        })
    });
    let mut pool = GpuDemPool::new(&ctx, 4, lab.sim().config()).expect("pool");
    for _ in 0..4 {
        let k = pool.acquire().expect("free sim");
        pool.sim_mut(k)
            .expect("sim")
            .upload(&chunk)
            .expect("upload");
    }
    g.bench_function(
        format!("pool_frame/4 x {} particles", sim.particles()),
        |b| {
            b.iter(|| {
                for k in 0..4 {
                    pool.sim_mut(k).expect("sim").wake().expect("wake");
                }
                pool.step_frame().expect("pool frame");
                ctx.wait_idle().expect("wait");
            })
        },
    );
    g.finish();
}

criterion_group!(benches, dem_gpu);
criterion_main!(benches);
