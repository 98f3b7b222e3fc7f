//! Heightfield benchmarks, grouped by stage: generation, I/O, sampling, filters and volume.
//!
//! `cargo bench -p granterra-core --bench heightfield` measures
//! - `generate/*`: each generator at 512 x 512 (fBm, dunes, ridges) and fBm at 1024 x 1024;
//! - `io/*`: saving and loading a 1024 x 1024 terrain as 16-bit PNG and as float32 `.npy`;
//! - `sample/bilinear_1m` and `sample/normal_1m`: one million random world points;
//! - `filter/*`: the 3x3 Gaussian over a 1024 x 1024 grid and over a 64 x 64 patch, and the
//!   border ring (2 samples) of a 64 x 64 patch, the conversion's seam filter;
//! - `volume/1024`: the trapezoidal volume of a 1024 x 1024 grid.

#![expect(
    missing_docs,
    reason = "criterion_group! generates an undocumented function"
)]

use std::hint::black_box;

use criterion::{Criterion, criterion_group, criterion_main};
use granterra_core::heightfield::{
    GeneratorKind, GeneratorSpec, Heightfield, LoadOptions, Rect, generate, load, save_npy,
    save_png16,
};

fn terrain(kind: GeneratorKind, n: usize) -> Heightfield {
    generate(&GeneratorSpec {
        kind,
        size: [n, n],
        seed: 1,
        ..GeneratorSpec::default()
    })
    .unwrap()
}

fn bench_generate(c: &mut Criterion) {
    let mut g = c.benchmark_group("generate");
    g.sample_size(10);
    for (name, kind) in [
        ("fbm_512", GeneratorKind::Fbm),
        ("dunes_512", GeneratorKind::Dunes),
        ("ridges_512", GeneratorKind::Ridges),
    ] {
        g.bench_function(name, |b| b.iter(|| terrain(kind, 512)));
    }
    g.bench_function("fbm_1024", |b| b.iter(|| terrain(GeneratorKind::Fbm, 1024)));
    g.finish();
}

fn bench_io(c: &mut Criterion) {
    let hf = terrain(GeneratorKind::Fbm, 1024);
    let dir = std::env::temp_dir().join(format!("granterra-bench-hf-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let png = dir.join("t.png");
    let npy = dir.join("t.npy");
    let range = [0.0, 8.0];
    let opts = LoadOptions {
        height_range_m: range,
        ..LoadOptions::default()
    };
    let mut g = c.benchmark_group("io");
    g.sample_size(10);
    g.bench_function("save_png16_1024", |b| {
        b.iter(|| save_png16(&hf, &png, range).unwrap())
    });
    g.bench_function("load_png16_1024", |b| b.iter(|| load(&png, &opts).unwrap()));
    g.bench_function("save_npy_1024", |b| b.iter(|| save_npy(&hf, &npy).unwrap()));
    g.bench_function("load_npy_1024", |b| b.iter(|| load(&npy, &opts).unwrap()));
    g.finish();
    let _ = std::fs::remove_dir_all(&dir);
}

fn bench_sample(c: &mut Criterion) {
    let hf = terrain(GeneratorKind::Dunes, 1024);
    let mut s = 0x1234_5678_9abc_def0u64;
    let points: Vec<[f32; 2]> = (0..1_000_000)
        .map(|_| {
            s = s
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            let x = (s >> 40) as f32 / (1u64 << 24) as f32 * 1023.0;
            let z = ((s >> 16) & 0xFF_FFFF) as f32 / (1u64 << 24) as f32 * 1023.0;
            [x, z]
        })
        .collect();
    let mut g = c.benchmark_group("sample");
    g.sample_size(10);
    g.bench_function("bilinear_1m", |b| {
        b.iter(|| {
            points
                .iter()
                .map(|&[x, z]| hf.sample_bilinear(x, z))
                .sum::<f32>()
        })
    });
    g.bench_function("normal_1m", |b| {
        b.iter(|| {
            points
                .iter()
                .map(|&[x, z]| hf.normal_at(x, z).y)
                .sum::<f32>()
        })
    });
    g.finish();
}

fn bench_filter(c: &mut Criterion) {
    let base = terrain(GeneratorKind::Ridges, 1024);
    let patch = Rect {
        x0: 300,
        z0: 400,
        w: 64,
        h: 64,
    };
    let mut g = c.benchmark_group("filter");
    g.sample_size(10);
    let mut hf = base.clone();
    g.bench_function("gaussian_1024", |b| {
        b.iter(|| hf.gaussian_3x3(black_box(hf.full_rect())).unwrap())
    });
    g.bench_function("gaussian_patch_64", |b| {
        b.iter(|| hf.gaussian_3x3(black_box(patch)).unwrap())
    });
    g.bench_function("border_ring2_patch_64", |b| {
        b.iter(|| hf.gaussian_3x3_border(black_box(patch), 2).unwrap())
    });
    g.finish();
    let mut g = c.benchmark_group("volume");
    g.bench_function("1024", |b| b.iter(|| base.volume_above(black_box(1.0))));
    g.finish();
}

criterion_group!(
    benches,
    bench_generate,
    bench_io,
    bench_sample,
    bench_filter
);
criterion_main!(benches);
