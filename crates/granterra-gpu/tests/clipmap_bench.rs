//! The paper's Table 1 benchmark as an on-demand test (ignored by default); prints the report
//! as JSON. `GRANTERRA_BENCH_FRAMES`, `GRANTERRA_BENCH_RUNS` and `GRANTERRA_BENCH_TERRAINS`
//! (how many of the ten) shorten it, e.g. on a software rasteriser:
//! `GRANTERRA_BENCH_FRAMES=3 GRANTERRA_BENCH_RUNS=2 cargo test -p granterra-gpu --test clipmap_bench -- --ignored --nocapture`.

use granterra_gpu::clipmap::bench::{self, ClipmapBenchOptions};
use granterra_gpu::context::gpu_test_context;

fn env_u32(name: &str, default: u32) -> u32 {
    std::env::var(name)
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(default)
}

#[test]
#[ignore = "the full benchmark; run on demand"]
fn paper_table1_benchmark() {
    let Some(ctx) = gpu_test_context("paper_table1_benchmark") else {
        return;
    };
    let mut options = ClipmapBenchOptions {
        runs: env_u32("GRANTERRA_BENCH_RUNS", 5),
        frames_per_run: env_u32("GRANTERRA_BENCH_FRAMES", 200),
        ..Default::default()
    };
    let keep = env_u32("GRANTERRA_BENCH_TERRAINS", 10) as usize;
    if keep < options.terrains.len() {
        // Keep both sizes represented: the first half from the 512s, the rest from the 1024s.
        let small = keep.div_ceil(2).min(6);
        let large = (keep - small).min(4);
        let all = std::mem::take(&mut options.terrains);
        options.terrains = all[..small]
            .iter()
            .chain(&all[6..6 + large])
            .cloned()
            .collect();
    }
    let report = bench::run(&ctx, &options, |r| {
        eprintln!(
            "{:<16} shadows={:<5} {:>9.1} +- {:>7.1} fps  {:>7} triangles  levels {} (finest drawn {})",
            r.terrain, r.shadows, r.fps_mean, r.fps_std, r.triangles_per_frame, r.levels, r.finest_drawn_level
        );
    })
    .unwrap();
    assert_eq!(report.results.len(), options.terrains.len() * 2);
    println!("{}", serde_json::to_string_pretty(&report).unwrap());
}
