//! The `dem` benchmark as an ignored test, for measuring without the CLI:
//! `GRANTERRA_BENCH_GRANULES=5832 GRANTERRA_BENCH_STEPS=2000 GRANTERRA_BENCH_THREADS=2 cargo test --release -p granterra-core --test granular_bench -- --ignored --nocapture`

use granterra_core::granular::bench::{DemBenchOptions, dem_bench};

fn env(name: &str, default: usize) -> usize {
    std::env::var(name)
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(default)
}

#[test]
#[ignore = "benchmark; run explicitly in the release profile"]
fn dem_bench_report() {
    let opts = DemBenchOptions {
        granules: env("GRANTERRA_BENCH_GRANULES", 5832),
        steps: env("GRANTERRA_BENCH_STEPS", 2000),
        threads: env("GRANTERRA_BENCH_THREADS", 2),
        ..DemBenchOptions::default()
    };
    let r = dem_bench(&opts).unwrap();
    println!("{}", serde_json::to_string_pretty(&r).unwrap());
    assert!(r.particle_steps_per_s > 0.0);
}

/// A small bed runs and reports consistent numbers (not timed).
#[test]
fn dem_bench_small_bed_reports() {
    let r = dem_bench(&DemBenchOptions {
        granules: 200,
        steps: 20,
        threads: 1,
        ..DemBenchOptions::default()
    })
    .unwrap();
    assert!(r.granules >= 150 && r.granules <= 300, "{}", r.granules);
    assert_eq!(r.particles, 4 * r.granules);
    assert!(r.substeps_per_frame >= 1);
    assert!(r.bytes_per_particle > 100.0);
    assert!(r.contacts > 0);
}
