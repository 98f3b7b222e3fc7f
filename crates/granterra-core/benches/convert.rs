//! Conversion benchmarks, `cargo bench -p granterra-core --bench convert`, on a 51.5 m patch of
//! 0.25 m particles, 2 m deep, over a rolling 64 m terrain of 1 m cells (102,744 granules of
//! which 78,415 live; 410,976 particles; figures in docs/convert-bench.md):
//! - `convert/to_granules_100k`: heightfield -> granules, chunks included;
//! - `convert/depth_render_1024`: the CPU sphere-impostor depth render at 1024 x 1024;
//! - `convert/splice_1024`: depth -> height, sampling, Gaussian, splice and border blend;
//! - `convert/to_heightfield_1024`: the whole granules -> heightfield conversion on the CPU.
//!
//! The set-up is `granterra_core::convert::bench` (shared with `granterra bench convert`).
//! The particles are the unsettled granules of the conversion (the timing does not depend on
//! settling).

#![expect(
    missing_docs,
    reason = "criterion_group! generates an undocumented function"
)]

use std::hint::black_box;

use criterion::{Criterion, criterion_group, criterion_main};
use granterra_core::convert::bench::{bench_terrain, placed_positions};
use granterra_core::convert::{
    ToGranulesOptions, ToHeightfieldOptions, camera_for_patch, depth_render, splice_depth,
    to_granules, to_heightfield,
};

fn bench(c: &mut Criterion) {
    let (hf, spec) = bench_terrain();
    let opts = ToGranulesOptions::default();
    let patch = to_granules(&hf, &spec, &opts).unwrap();
    let positions = placed_positions(&patch);
    eprintln!(
        "{} granules ({} live), {} particles",
        patch.granules(),
        patch.live,
        positions.len()
    );
    let mut g = c.benchmark_group("convert");
    g.sample_size(10);
    g.bench_function("to_granules_100k", |b| {
        b.iter(|| black_box(to_granules(&hf, &spec, &opts).unwrap()))
    });
    let r = 0.5 * spec.particle_scale_m;
    let cam = camera_for_patch(&hf, &spec, &positions, r).unwrap();
    g.bench_function("depth_render_1024", |b| {
        b.iter(|| black_box(depth_render(&positions, r, &cam, 1024, 1024).unwrap()))
    });
    let img = depth_render(&positions, r, &cam, 1024, 1024).unwrap();
    g.bench_function("splice_1024", |b| {
        b.iter(|| {
            let mut h = hf.clone();
            black_box(splice_depth(&mut h, &spec, &img, &ToHeightfieldOptions::default()).unwrap())
        })
    });
    g.bench_function("to_heightfield_1024", |b| {
        b.iter(|| {
            let mut h = hf.clone();
            black_box(
                to_heightfield(
                    &mut h,
                    &spec,
                    &positions,
                    r,
                    &ToHeightfieldOptions::default(),
                )
                .unwrap(),
            )
        })
    });
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
