//! Clipmap geometry and level-texture updates on the CPU: footprint counts against the closed
//! forms, nesting without cracks or overlaps for all four trim positions, level origins, and
//! toroidal updates and dirty-rectangle edits against full rebuilds.

use std::collections::HashSet;

use granterra_core::heightfield::{Heightfield, Rect};
use granterra_gpu::clipmap::geometry::Footprints;
use granterra_gpu::clipmap::levels::{expected_level_texels, grid_sample};
use granterra_gpu::clipmap::{
    ClipmapLevelsCpu, ClipmapOptions, FootprintKind, LevelLayout, TrimPosition,
};

/// A small deterministic generator (xorshift), so the tests need no external crate.
struct Rng(u64);
impl Rng {
    fn next(&mut self) -> u64 {
        self.0 ^= self.0 << 13;
        self.0 ^= self.0 >> 7;
        self.0 ^= self.0 << 17;
        self.0
    }
    fn range(&mut self, lo: i64, hi: i64) -> i64 {
        lo + (self.next() % (hi - lo) as u64) as i64
    }
    fn unit(&mut self) -> f64 {
        (self.next() >> 11) as f64 / (1u64 << 53) as f64
    }
}

fn random_heightfield(w: usize, d: usize, seed: u64) -> Heightfield {
    let mut rng = Rng(seed);
    let data = (0..w * d).map(|_| (rng.unit() * 50.0) as f32).collect();
    Heightfield::from_vec(w, d, 1.0, data).unwrap()
}

#[test]
fn footprint_counts_match_the_closed_forms() {
    for n in [15, 31, 63, 127, 255] {
        let layout = LevelLayout::new(n).unwrap();
        for kind in FootprintKind::ALL {
            let f = layout.footprint(kind);
            assert_eq!(
                f.vertices.len(),
                layout.footprint_vertices(kind),
                "n={n} {kind:?} vertices"
            );
            assert_eq!(
                f.triangles(),
                layout.footprint_triangles(kind),
                "n={n} {kind:?} triangles"
            );
            let unique: HashSet<_> = f.vertices.iter().collect();
            assert_eq!(
                unique.len(),
                f.vertices.len(),
                "n={n} {kind:?} duplicate vertices"
            );
            assert!(f.indices.iter().all(|&i| (i as usize) < f.vertices.len()));
        }
        let count = |trim, degenerate| -> usize {
            layout
                .level_instances(trim, degenerate)
                .iter()
                .map(|(k, _)| layout.footprint(*k).triangles())
                .sum()
        };
        let m = layout.m() as usize;
        let nn = n as usize;
        for pos in TrimPosition::ALL {
            assert_eq!(
                count(Some(pos), true),
                layout.ring_level_triangles(),
                "n={n}"
            );
        }
        assert_eq!(count(None, true), layout.finest_level_triangles(), "n={n}");
        // Independently: the ring covers (n-1)^2 - (2m)^2 quads, the trim 4m - 1 quads, the
        // centre (2m)^2 quads; the degenerate ring has (n - 1) / 2 triangles per side.
        let ring_quads = (nn - 1) * (nn - 1) - 4 * m * m;
        assert_eq!(
            layout.ring_level_triangles(),
            2 * ring_quads + 2 * (4 * m - 1) + 2 * (nn - 1)
        );
        assert_eq!(
            layout.finest_level_triangles(),
            2 * (nn - 1) * (nn - 1) + 2 * (nn - 1)
        );
        // 12 blocks, 4 fix-ups, trim or centre, degenerate ring.
        assert_eq!(
            layout
                .level_instances(Some(TrimPosition::SouthWest), true)
                .len(),
            18
        );
        let footprints = Footprints::new(&layout);
        assert_eq!(footprints.ranges.len(), FootprintKind::ALL.len());
    }
    // The default n = 255: 97,282 triangles per ring level.
    assert_eq!(
        LevelLayout::new(255).unwrap().ring_level_triangles(),
        97_282
    );
}

#[test]
fn layout_refuses_bad_n_and_options_name_the_field() {
    for n in [0, 7, 16, 100, 254, 256, 2047] {
        assert!(LevelLayout::new(n).is_none(), "n = {n} accepted");
    }
    let e = ClipmapOptions {
        n: 100,
        ..Default::default()
    }
    .validate()
    .unwrap_err();
    assert!(e.to_string().contains("ClipmapOptions::n"), "{e}");
    let e = ClipmapOptions {
        levels: Some(0),
        ..Default::default()
    }
    .validate()
    .unwrap_err();
    assert!(e.to_string().contains("ClipmapOptions::levels"), "{e}");
    let e = ClipmapOptions {
        sun_direction: [0.0; 3],
        ..Default::default()
    }
    .validate()
    .unwrap_err();
    assert!(e.to_string().contains("sun_direction"), "{e}");
    let e = ClipmapOptions {
        shadows: true,
        shadow_map_size: 4,
        ..Default::default()
    }
    .validate()
    .unwrap_err();
    assert!(e.to_string().contains("shadow_map_size"), "{e}");
    assert!(ClipmapOptions::default().validate().is_ok());
}

#[test]
fn derived_levels_cover_the_terrain_from_a_corner() {
    for (side, expect) in [(129usize, 2u32), (257, 3), (512, 4), (1024, 5), (4097, 7)] {
        let hf = Heightfield::new(side, side, 1.0).unwrap();
        let l = ClipmapOptions::derived_levels(255, &hf);
        assert_eq!(l, expect, "side {side}");
        // The coarsest half-extent reaches across the terrain; one level fewer would not.
        let half = 127.0 * f64::from(1u32 << (l - 1));
        assert!(half >= (side - 1) as f64);
        assert!(l == 1 || half / 2.0 < (side - 1) as f64);
    }
}

#[test]
fn level_origins_nest_and_follow_the_viewer() {
    let mut rng = Rng(0x5eed);
    for n in [15, 31, 255] {
        let layout = LevelLayout::new(n).unwrap();
        let m = layout.m() as i64;
        let levels = 6;
        for _ in 0..500 {
            let v = [rng.unit() * 4000.0 - 2000.0, rng.unit() * 4000.0 - 2000.0];
            let o = layout.level_origins(v, levels);
            for l in 0..levels as usize {
                let s = (1i64 << l) as f64;
                for a in 0..2 {
                    let centre = (o[l][a] as f64 + (n - 1) as f64 / 2.0) * s;
                    assert!(
                        (centre - v[a]).abs() <= s + 1e-9,
                        "level {l} centre {centre} viewer {}",
                        v[a]
                    );
                    if l + 1 < levels as usize {
                        assert_eq!(
                            o[l][a] % 2,
                            0,
                            "level {l} origin must lie on the coarser grid"
                        );
                        let d = o[l][a] / 2 - o[l + 1][a];
                        assert!(
                            d == m - 1 || d == m,
                            "level {l} sits at {d} in its coarser level"
                        );
                    }
                }
            }
        }
    }
}

type P = (i64, i64);

/// Non-degenerate and degenerate triangles of all drawn levels, in finest grid units.
struct World {
    tris: Vec<[P; 3]>,
    degenerate: Vec<(usize, [P; 3])>,
    per_level: Vec<Vec<[P; 3]>>,
}

fn world_triangles(layout: &LevelLayout, origins: &[[i64; 2]]) -> (World, Vec<TrimPosition>) {
    let levels = origins.len();
    let mut w = World {
        tris: Vec::new(),
        degenerate: Vec::new(),
        per_level: vec![Vec::new(); levels],
    };
    let mut trims = Vec::new();
    for l in 0..levels {
        let trim = (l > 0).then(|| layout.trim_position(origins[l - 1], origins[l]));
        if let Some(t) = trim {
            trims.push(t);
        }
        let o = origins[l];
        for (kind, off) in layout.level_instances(trim, l + 1 < levels) {
            let f = layout.footprint(kind);
            for t in f.indices.chunks(3) {
                let p = |i: u32| -> P {
                    let v = f.vertices[i as usize];
                    (
                        (o[0] + off[0] as i64 + v[0] as i64) << l,
                        (o[1] + off[1] as i64 + v[1] as i64) << l,
                    )
                };
                let tri = [p(t[0]), p(t[1]), p(t[2])];
                let area2 = (tri[1].0 - tri[0].0) * (tri[2].1 - tri[0].1)
                    - (tri[2].0 - tri[0].0) * (tri[1].1 - tri[0].1);
                if kind == FootprintKind::DegenerateRing {
                    assert_eq!(area2, 0, "degenerate ring triangle with area");
                    w.degenerate.push((l, tri));
                } else {
                    assert_ne!(area2, 0, "{kind:?} has a zero-area triangle");
                    w.tris.push(tri);
                    w.per_level[l].push(tri);
                }
            }
        }
    }
    (w, trims)
}

fn inside(t: &[P; 3], x: f64, z: f64) -> bool {
    let e =
        |a: P, b: P| (b.0 - a.0) as f64 * (z - a.1 as f64) - (b.1 - a.1) as f64 * (x - a.0 as f64);
    let (d0, d1, d2) = (e(t[0], t[1]), e(t[1], t[2]), e(t[2], t[0]));
    (d0 > 0.0 && d1 > 0.0 && d2 > 0.0) || (d0 < 0.0 && d1 < 0.0 && d2 < 0.0)
}

#[expect(
    clippy::needless_range_loop,
    reason = "each level is indexed with its coarser neighbour"
)]
fn check_nesting(layout: &LevelLayout, origins: &[[i64; 2]]) -> Vec<TrimPosition> {
    let levels = origins.len();
    let (w, trims) = world_triangles(layout, origins);
    let n = layout.n as i64;
    let top = levels - 1;
    let lo = (origins[top][0] << top, origins[top][1] << top);
    let side = (n - 1) << top;
    // Every sample of the coarsest square is covered exactly once: no gaps, no overlaps.
    let cells = (side * side) as usize;
    let mut cover = vec![0u32; cells * 2];
    let offsets = [(0.3, 0.6), (0.7, 0.2)];
    for t in &w.tris {
        let x0 = t.iter().map(|p| p.0).min().unwrap();
        let x1 = t.iter().map(|p| p.0).max().unwrap();
        let z0 = t.iter().map(|p| p.1).min().unwrap();
        let z1 = t.iter().map(|p| p.1).max().unwrap();
        for z in z0..z1 {
            for x in x0..x1 {
                for (k, (ox, oz)) in offsets.iter().enumerate() {
                    if inside(t, x as f64 + ox, z as f64 + oz) {
                        let (cx, cz) = (x - lo.0, z - lo.1);
                        assert!(
                            (0..side).contains(&cx) && (0..side).contains(&cz),
                            "triangle {t:?} outside the coarsest square"
                        );
                        cover[((cz * side + cx) as usize) * 2 + k] += 1;
                    }
                }
            }
        }
    }
    for (i, &c) in cover.iter().enumerate() {
        let cell = i as i64 / 2;
        let (x, z) = (lo.0 + cell % side, lo.1 + cell / side);
        assert_eq!(
            c,
            1,
            "sample ({x}, {z}, {}) covered {c} times, origins {origins:?}",
            i % 2
        );
    }

    // Every outer-boundary vertex of level l lies on a vertex or an edge of level l + 1, and
    // the degenerate triangles sit exactly on level l's boundary vertices that are not coarse
    // vertices (the T-junctions).
    for l in 0..levels - 1 {
        let mut coarse_points = HashSet::new();
        let mut coarse_vertices = HashSet::new();
        for t in &w.per_level[l + 1] {
            for i in 0..3 {
                let (a, b) = (t[i], t[(i + 1) % 3]);
                coarse_vertices.insert(a);
                let steps = (b.0 - a.0).abs().max((b.1 - a.1).abs());
                for s in 0..=steps {
                    let px = a.0 + (b.0 - a.0) * s / steps;
                    let pz = a.1 + (b.1 - a.1) * s / steps;
                    coarse_points.insert((px, pz));
                }
            }
        }
        let o = (origins[l][0] << l, origins[l][1] << l);
        let step = 1i64 << l;
        let mut boundary = Vec::new();
        for i in 0..n - 1 {
            boundary.push((o.0 + i * step, o.1));
            boundary.push((o.0 + (n - 1) * step, o.1 + i * step));
            boundary.push((o.0 + (i + 1) * step, o.1 + (n - 1) * step));
            boundary.push((o.0, o.1 + (i + 1) * step));
        }
        let mut t_junctions = HashSet::new();
        for p in &boundary {
            assert!(
                coarse_points.contains(p),
                "level {l} boundary vertex {p:?} off level {} edges",
                l + 1
            );
            if !coarse_vertices.contains(p) {
                t_junctions.insert(*p);
            }
        }
        assert_eq!(
            t_junctions.len() as i64,
            4 * (n - 1) / 2,
            "level {l}: half the boundary vertices are T-junctions"
        );
        let middles: HashSet<P> = w
            .degenerate
            .iter()
            .filter(|(dl, _)| *dl == l)
            .map(|(_, t)| t[1])
            .collect();
        assert_eq!(
            middles, t_junctions,
            "level {l}: degenerate triangles must sit on the T-junctions"
        );
    }
    trims
}

#[test]
fn adjacent_levels_meet_without_cracks_for_all_four_trims() {
    let mut rng = Rng(0xc0ffee);
    for n in [15, 31] {
        let layout = LevelLayout::new(n).unwrap();
        let levels = 4u32;
        let mut seen: Vec<HashSet<TrimPosition>> = vec![HashSet::new(); levels as usize - 1];
        let mut viewers: Vec<[f64; 2]> = Vec::new();
        // Step the viewer across two coarse cells in each axis so every trim position appears
        // at every level, then add random positions.
        for i in 0..9 {
            for j in 0..9 {
                viewers.push([i as f64 * 2.03 + 100.0, j as f64 * 1.97 - 50.0]);
            }
        }
        for _ in 0..10 {
            viewers.push([rng.unit() * 600.0 - 300.0, rng.unit() * 600.0 - 300.0]);
        }
        for v in viewers {
            let origins = layout.level_origins(v, levels);
            for (l, t) in check_nesting(&layout, &origins).into_iter().enumerate() {
                seen[l].insert(t);
            }
        }
        for (l, s) in seen.iter().enumerate() {
            assert_eq!(s.len(), 4, "n={n}: level {} saw trims {s:?}", l + 1);
        }
    }
}

#[test]
fn toroidal_updates_after_random_moves_equal_full_rebuilds() {
    let mut hf = random_heightfield(200, 170, 11);
    hf.set_origin([0.0, 0.0]);
    let layout = LevelLayout::new(31).unwrap();
    let levels = 4;
    let t = layout.texture_size();
    let mut rng = Rng(77);
    let mut v = [20.0f64, 30.0];
    let mut mirror = ClipmapLevelsCpu::new(&hf, t, &layout.level_origins(v, levels));
    let mut small_moves = 0;
    for step in 0..300 {
        match rng.next() % 10 {
            // Jumps (some far off the heightfield, some larger than a level).
            0 => v = [rng.unit() * 600.0 - 200.0, rng.unit() * 600.0 - 200.0],
            1 => v = [v[0] + rng.unit() * 80.0 - 40.0, v[1]],
            _ => v = [v[0] + rng.unit() * 6.0 - 3.0, v[1] + rng.unit() * 6.0 - 3.0],
        }
        let origins = layout.level_origins(v, levels);
        let before = mirror.origins();
        let regions = mirror.update(&hf, &origins, &[]);
        let full = ClipmapLevelsCpu::new(&hf, t, &origins);
        assert_eq!(
            mirror, full,
            "step {step}: toroidal update differs from a full rebuild"
        );
        // Uploads are only the exposed strips: for each level that moved by (dx, dz), exactly
        // T * |dx| + (T - |dx|) * |dz| texels when the move is smaller than the texture.
        let mut expect = 0u64;
        let mut all_small = true;
        for (o, n) in before.iter().zip(&origins) {
            let dx = (n[0] - o[0]).unsigned_abs();
            let dz = (n[1] - o[1]).unsigned_abs();
            if dx >= t as u64 || dz >= t as u64 {
                expect += t as u64 * t as u64;
                all_small = false;
            } else {
                expect += t as u64 * dx + (t as u64 - dx) * dz;
            }
        }
        let uploaded: u64 = regions.iter().map(|r| r.texels()).sum();
        assert_eq!(uploaded, expect, "step {step}");
        if all_small && uploaded > 0 {
            small_moves += 1;
            assert!(uploaded < levels as u64 * t as u64 * t as u64 / 2);
        }
        for r in &regions {
            assert!(r.x0 + r.w <= t && r.z0 + r.h <= t, "region {r:?} wraps");
        }
    }
    assert!(
        small_moves > 50,
        "too few incremental moves exercised: {small_moves}"
    );
}

#[test]
fn a_dirty_rect_rewrites_exactly_the_touched_texels_of_every_level() {
    let (w, d) = (181usize, 157usize);
    let mut hf = random_heightfield(w, d, 5);
    let layout = LevelLayout::new(31).unwrap();
    let levels = 4u32;
    let t = layout.texture_size() as i64;
    let mut rng = Rng(99);
    let mut v = [60.0, 70.0];
    let mut mirror = ClipmapLevelsCpu::new(&hf, t as u32, &layout.level_origins(v, levels));
    let _ = hf.take_dirty();
    let mut levels_touched = HashSet::new();
    for step in 0..60 {
        // Edit a random rectangle (sometimes on the heightfield's edges, where clamping
        // makes the edit reach grid points beyond the edge).
        let x0 = if step % 5 == 0 {
            0
        } else {
            rng.range(0, w as i64 - 1) as usize
        };
        let z0 = if step % 7 == 0 {
            0
        } else {
            rng.range(0, d as i64 - 1) as usize
        };
        let rw = if step % 6 == 0 {
            w - x0
        } else {
            rng.range(1, 20).min((w - x0) as i64) as usize
        };
        let rh = rng.range(1, 20).min((d - z0) as i64) as usize;
        let rect = Rect {
            x0,
            z0,
            w: rw,
            h: rh,
        };
        let heights: Vec<f32> = (0..rw * rh)
            .map(|_| 100.0 + (rng.unit() * 10.0) as f32)
            .collect();
        hf.write_region(rect, &heights).unwrap();
        let dirty = hf.take_dirty();
        assert!(!dirty.is_empty());
        let before = mirror.clone();
        if step % 3 == 0 {
            v = [v[0] + rng.unit() * 8.0 - 4.0, v[1] + rng.unit() * 8.0 - 4.0];
        }
        let origins = layout.level_origins(v, levels);
        let moved = origins != before.origins();
        let regions = mirror.update(&hf, &origins, &dirty);
        assert_eq!(
            mirror,
            ClipmapLevelsCpu::new(&hf, t as u32, &origins),
            "step {step}"
        );
        if moved {
            continue;
        }
        // Without a move, the regions are exactly the texels whose grid point samples inside
        // the rectangle, level by level, each written once.
        let mut written: HashSet<(u32, u32, u32)> = HashSet::new();
        for r in &regions {
            for z in r.z0..r.z0 + r.h {
                for x in r.x0..r.x0 + r.w {
                    assert!(written.insert((r.level, x, z)), "texel written twice");
                }
            }
        }
        let mut touched = HashSet::new();
        for l in 0..levels {
            let o = origins[l as usize];
            for j in o[1]..o[1] + t {
                for i in o[0]..o[0] + t {
                    let sx = (i << l).clamp(0, w as i64 - 1) as usize;
                    let sz = (j << l).clamp(0, d as i64 - 1) as usize;
                    if sx >= rect.x0 && sx < rect.x1() && sz >= rect.z0 && sz < rect.z1() {
                        touched.insert((l, i.rem_euclid(t) as u32, j.rem_euclid(t) as u32));
                        levels_touched.insert(l);
                    }
                }
            }
        }
        assert_eq!(written, touched, "step {step}: rect {rect:?}");
        // Texels outside the touched set keep their values.
        for l in 0..levels as usize {
            for (k, (a, b)) in before.levels()[l]
                .texels
                .iter()
                .zip(&mirror.levels()[l].texels)
                .enumerate()
            {
                let key = (l as u32, (k as i64 % t) as u32, (k as i64 / t) as u32);
                if !touched.contains(&key) {
                    assert_eq!(a, b, "untouched texel {key:?} changed");
                }
            }
        }
    }
    assert_eq!(
        levels_touched.len(),
        levels as usize,
        "edits must have reached every level"
    );
}

#[test]
fn level_texels_sample_the_heightfield_with_clamp_to_edge() {
    let hf = random_heightfield(40, 30, 3);
    let layout = LevelLayout::new(15).unwrap();
    let t = layout.texture_size();
    for level in 0..3u32 {
        let origin = [-7i64, 5];
        let texels = expected_level_texels(&hf, level, origin, t);
        for j in origin[1]..origin[1] + t as i64 {
            for i in origin[0]..origin[0] + t as i64 {
                let k = (j.rem_euclid(t as i64) * t as i64 + i.rem_euclid(t as i64)) as usize;
                let sx = (i * (1 << level)).clamp(0, 39) as usize;
                let sz = (j * (1 << level)).clamp(0, 29) as usize;
                assert_eq!(texels[k], hf.get(sx, sz));
                assert_eq!(texels[k], grid_sample(&hf, level, i, j));
            }
        }
    }
}

/// `Globals` in common.wgsl: two mat4x4 (128 bytes), eight vec4 (128) and 16 level vec4 (256).
/// (The pipeline also checks it: the bind group layout's minimum binding size is this size.)
#[test]
fn globals_uniform_matches_the_wgsl_layout() {
    assert_eq!(
        granterra_gpu::clipmap::renderer::GLOBALS_SIZE,
        128 + 8 * 16 + 16 * 16
    );
}
