//! Heightfield operations: bilinear sampling and normals, region I/O, the 3x3 Gaussian
//! filters, volumes and dirty-rectangle tracking.

use granterra_core::heightfield::{Heightfield, HeightfieldError, Rect};

/// Small deterministic generator for test data (xorshift64*).
struct Rng(u64);
impl Rng {
    fn next(&mut self) -> u64 {
        self.0 ^= self.0 >> 12;
        self.0 ^= self.0 << 25;
        self.0 ^= self.0 >> 27;
        self.0.wrapping_mul(0x2545_F491_4F6C_DD1D)
    }
    fn f32(&mut self, lo: f32, hi: f32) -> f32 {
        lo + (self.next() >> 40) as f32 / (1u64 << 24) as f32 * (hi - lo)
    }
}

/// `h = c + a * wx + b * wz` sampled on a grid with the given origin and cell size.
fn plane(w: usize, d: usize, cell: f32, origin: [f32; 2], [a, b, c]: [f64; 3]) -> Heightfield {
    let mut data = Vec::with_capacity(w * d);
    for z in 0..d {
        for x in 0..w {
            let wx = f64::from(origin[0]) + x as f64 * f64::from(cell);
            let wz = f64::from(origin[1]) + z as f64 * f64::from(cell);
            data.push((c + a * wx + b * wz) as f32);
        }
    }
    let mut hf = Heightfield::from_vec(w, d, cell, data).unwrap();
    hf.set_origin(origin);
    hf.take_dirty();
    hf
}

fn random_field(w: usize, d: usize, seed: u64) -> Heightfield {
    let mut rng = Rng(seed);
    let data = (0..w * d).map(|_| rng.f32(-3.0, 9.0)).collect();
    Heightfield::from_vec(w, d, 1.0, data).unwrap()
}

#[test]
fn bilinear_is_exact_on_tilted_planes() {
    let mut rng = Rng(11);
    for (k, coeffs) in [
        [0.3, -0.7, 12.0],
        [-2.5, 0.0, -40.0],
        [0.0, 1.75, 3.0],
        [0.01, 0.02, 0.0],
    ]
    .into_iter()
    .enumerate()
    {
        let origin = [-20.0 + k as f32 * 7.0, 5.5];
        let cell = [0.5f32, 1.0, 2.0, 0.25][k];
        let hf = plane(33, 21, cell, origin, coeffs);
        let [ex, ez] = hf.extent();
        let [a, b, c] = coeffs;
        for _ in 0..2000 {
            let wx = origin[0] + rng.f32(0.0, ex);
            let wz = origin[1] + rng.f32(0.0, ez);
            let want = c + a * f64::from(wx) + b * f64::from(wz);
            let got = f64::from(hf.sample_bilinear(wx, wz));
            assert!(
                (got - want).abs() <= 1e-5 * (1.0 + want.abs()),
                "{got} vs {want}"
            );
            // The slope and normal are exact on a plane too.
            let [gx, gz] = hf.gradient_at(wx, wz);
            assert!(
                (f64::from(gx) - a).abs() < 1e-4 * (1.0 + a.abs()),
                "dh/dx {gx} vs {a}"
            );
            assert!(
                (f64::from(gz) - b).abs() < 1e-4 * (1.0 + b.abs()),
                "dh/dz {gz} vs {b}"
            );
            let n = hf.normal_at(wx, wz);
            let len = (a * a + b * b + 1.0).sqrt();
            let want_n = [-a / len, 1.0 / len, -b / len];
            for (g, w) in n.to_array().iter().zip(want_n) {
                assert!((f64::from(*g) - w).abs() < 1e-4);
            }
        }
        // At sample positions bilinear returns the sample itself.
        let [sx, sz] = hf.sample_to_world(7, 9);
        assert_eq!(hf.sample_bilinear(sx, sz), hf.get(7, 9));
        // Outside the grid the point is clamped onto the edge.
        let edge = hf.sample_bilinear(origin[0] + ex, origin[1] + ez / 2.0);
        assert_eq!(
            hf.sample_bilinear(origin[0] + ex + 100.0, origin[1] + ez / 2.0),
            edge
        );
        assert_eq!(
            hf.sample_bilinear(origin[0] - 1e6, origin[1] - 1e6),
            hf.get(0, 0)
        );
    }
}

#[test]
fn bilinear_interpolates_between_samples_of_rough_terrain() {
    let hf = random_field(9, 7, 5);
    let mut rng = Rng(6);
    for _ in 0..500 {
        let (wx, wz) = (rng.f32(0.0, 8.0), rng.f32(0.0, 6.0));
        let (x0, z0) = ((wx.floor() as usize).min(7), (wz.floor() as usize).min(5));
        let (fx, fz) = (wx - x0 as f32, wz - z0 as f32);
        let want = hf.get(x0, z0) * (1.0 - fx) * (1.0 - fz)
            + hf.get(x0 + 1, z0) * fx * (1.0 - fz)
            + hf.get(x0, z0 + 1) * (1.0 - fx) * fz
            + hf.get(x0 + 1, z0 + 1) * fx * fz;
        assert!((hf.sample_bilinear(wx, wz) - want).abs() < 1e-4);
    }
}

#[test]
fn a_plane_stays_a_plane_under_the_gaussian() {
    let coeffs = [0.35, -0.6, 4.0];
    let original = plane(40, 30, 0.5, [3.0, -2.0], coeffs);
    let mut hf = original.clone();
    hf.gaussian_3x3(hf.full_rect()).unwrap();
    let mut changed_edge = 0;
    for z in 0..30 {
        for x in 0..40 {
            let (a, b) = (original.get(x, z), hf.get(x, z));
            if x == 0 || z == 0 || x == 39 || z == 29 {
                changed_edge += usize::from(a != b);
            } else {
                assert!(
                    (a - b).abs() < 1e-5 * (1.0 + a.abs()),
                    "({x}, {z}) {a} -> {b}"
                );
            }
        }
    }
    assert!(
        changed_edge > 0,
        "clamping at the grid edge bends a plane there"
    );
    // A region strictly inside the grid reads real neighbours: it stays a plane throughout.
    let mut hf = original.clone();
    let r = Rect {
        x0: 1,
        z0: 1,
        w: 38,
        h: 28,
    };
    hf.gaussian_3x3(r).unwrap();
    for (a, b) in original.data().iter().zip(hf.data()) {
        assert!((a - b).abs() < 1e-5 * (1.0 + a.abs()));
    }
}

#[test]
fn the_gaussian_smooths_and_keeps_constant_fields() {
    let mut hf = random_field(24, 24, 9);
    let before = hf.clone();
    hf.gaussian_3x3(hf.full_rect()).unwrap();
    // A 3x3 Gaussian is a weighted mean: it narrows the range and lowers the roughness.
    let rough = |h: &Heightfield| {
        let mut s = 0.0f64;
        for z in 0..24 {
            for x in 1..24 {
                s += f64::from(h.get(x, z) - h.get(x - 1, z)).powi(2);
            }
        }
        s
    };
    assert!(rough(&hf) < 0.5 * rough(&before));
    let max = |h: &Heightfield| h.data().iter().copied().fold(f32::MIN, f32::max);
    assert!(max(&hf) <= max(&before));
    // Value at an interior sample is exactly the kernel's weighted mean.
    let k = [[1.0, 2.0, 1.0], [2.0, 4.0, 2.0], [1.0, 2.0, 1.0]];
    let mut want = 0.0f32;
    for (dz, row) in k.iter().enumerate() {
        for (dx, w) in row.iter().enumerate() {
            want += w * before.get(10 + dx - 1, 12 + dz - 1);
        }
    }
    assert!((hf.get(10, 12) - want / 16.0).abs() < 1e-5);
    // A constant field is unchanged everywhere, edges included (clamping).
    let mut flat = Heightfield::from_vec(8, 5, 1.0, vec![2.5; 40]).unwrap();
    flat.gaussian_3x3(flat.full_rect()).unwrap();
    assert!(flat.data().iter().all(|&h| h == 2.5));
}

#[test]
fn the_border_filter_changes_only_the_border_ring() {
    let original = random_field(48, 40, 21);
    let mut smoothed_all = original.clone();
    smoothed_all.gaussian_3x3(smoothed_all.full_rect()).unwrap();
    for (rect, ring) in [
        (
            Rect {
                x0: 5,
                z0: 7,
                w: 20,
                h: 16,
            },
            2usize,
        ),
        (
            Rect {
                x0: 0,
                z0: 0,
                w: 48,
                h: 40,
            },
            1,
        ),
        (
            Rect {
                x0: 30,
                z0: 20,
                w: 18,
                h: 20,
            },
            3,
        ),
    ] {
        let mut hf = original.clone();
        hf.take_dirty();
        hf.gaussian_3x3_border(rect, ring).unwrap();
        let mut ring_changed = 0;
        for z in 0..40 {
            for x in 0..48 {
                let inside_rect = x >= rect.x0 && x < rect.x1() && z >= rect.z0 && z < rect.z1();
                let edge = if inside_rect {
                    (x - rect.x0)
                        .min(rect.x1() - 1 - x)
                        .min(z - rect.z0)
                        .min(rect.z1() - 1 - z)
                } else {
                    usize::MAX
                };
                let (a, b) = (original.get(x, z), hf.get(x, z));
                if edge < ring {
                    // Ring samples take exactly the full filter's value (same snapshot).
                    assert_eq!(b.to_bits(), smoothed_all.get(x, z).to_bits(), "({x}, {z})");
                    ring_changed += usize::from(a != b);
                } else {
                    assert_eq!(
                        a.to_bits(),
                        b.to_bits(),
                        "({x}, {z}) outside the ring changed"
                    );
                }
            }
        }
        let ring_len = rect.w * rect.h - (rect.w - 2 * ring) * (rect.h - 2 * ring);
        assert!(
            ring_changed > ring_len * 9 / 10,
            "{ring_changed} of {ring_len} changed"
        );
        assert_eq!(hf.take_dirty(), vec![rect]);
    }
    // A band straddling the seam of a splice: k samples either side of the rect's edge.
    let splice = Rect {
        x0: 10,
        z0: 10,
        w: 20,
        h: 16,
    };
    let mut hf = original.clone();
    hf.gaussian_3x3_border(splice.grown_within(2, 48, 40), 4)
        .unwrap();
    let mut band_changed = 0;
    for z in 0..40 {
        for x in 0..48 {
            let (dx, dz) = (x as i64, z as i64);
            let outside_dist = (10 - dx).max(dx - 29).max(10 - dz).max(dz - 25);
            // 2 and 1: outside the splice; 0: its edge; -1: one sample inside.
            let in_band = (-1..=2).contains(&outside_dist);
            let same = hf.get(x, z).to_bits() == original.get(x, z).to_bits();
            if in_band {
                band_changed += usize::from(!same);
            } else {
                assert!(same, "({x}, {z}) away from the seam changed");
            }
        }
    }
    let band_len = 24 * 20 - 16 * 12;
    assert!(
        band_changed > band_len * 9 / 10,
        "{band_changed} of {band_len}"
    );
    // Ring 0 does nothing; a ring wider than half the rect filters all of it.
    let r = Rect {
        x0: 2,
        z0: 2,
        w: 6,
        h: 5,
    };
    let mut hf = original.clone();
    hf.gaussian_3x3_border(r, 0).unwrap();
    assert_eq!(hf.data(), original.data());
    let mut a = original.clone();
    let mut b = original.clone();
    a.gaussian_3x3_border(r, 3).unwrap();
    b.gaussian_3x3(r).unwrap();
    assert_eq!(a.data(), b.data());
    // Rects outside the grid are refused, nothing changed.
    let mut hf = original.clone();
    let outside = Rect {
        x0: 40,
        z0: 0,
        w: 9,
        h: 4,
    };
    assert!(matches!(
        hf.gaussian_3x3_border(outside, 1),
        Err(HeightfieldError::RegionOutside(..))
    ));
    assert!(matches!(
        hf.gaussian_3x3(outside),
        Err(HeightfieldError::RegionOutside(..))
    ));
    assert_eq!(hf.data(), original.data());
}

#[test]
fn volumes_of_known_shapes() {
    // A tilted plane wholly above the datum: trapezoidal integration is exact.
    // h = 2 + 0.1 x + 0.05 z over [0, 20] x [0, 10] (cell 2 m): mean height 2 + 1 + 0.25.
    let hf = plane(11, 6, 2.0, [0.0, 0.0], [0.1, 0.05, 2.0]);
    let v = hf.volume_above(0.0);
    assert!((v - 200.0 * 3.25).abs() < 1e-3, "{v}");
    // Raising the datum by 1 m removes exactly the area.
    assert!((hf.volume_above(1.0) - 200.0 * 2.25).abs() < 1e-3);
    assert_eq!(hf.volume_above(100.0), 0.0);
    // A box of height 3 on a 0 floor with datum 0, 0.5 m cells.
    let mut data = vec![0.0f32; 21 * 21];
    for z in 5..=15 {
        for x in 5..=15 {
            data[z * 21 + x] = 3.0;
        }
    }
    let hf = Heightfield::from_vec(21, 21, 0.5, data).unwrap();
    // The box's own samples span 10 x 10 cells of 0.25 m^2: exactly 25 m^2 x 3 m.
    let inner = hf
        .region_volume(
            Rect {
                x0: 5,
                z0: 5,
                w: 11,
                h: 11,
            },
            0.0,
        )
        .unwrap();
    assert!((inner - 75.0).abs() < 1e-9, "{inner}");
    // Over the whole grid the sloping cells around it add half a cell ring (trapezoids).
    let ring = 4.0 * 10.0 * 0.25 * 1.5 + 4.0 * 0.25 * 0.75;
    assert!((hf.volume_above(0.0) - (75.0 + ring)).abs() < 1e-9);
    // A cone of radius 20 m and height 10 m: pi r^2 h / 3 within 0.5 %.
    let n = 81;
    let mut data = vec![0.0f32; n * n];
    for z in 0..n {
        for x in 0..n {
            let r = ((x as f32 - 40.0).powi(2) + (z as f32 - 40.0).powi(2)).sqrt() * 0.5;
            data[z * n + x] = (10.0 * (1.0 - r / 20.0)).max(0.0);
        }
    }
    let hf = Heightfield::from_vec(n, n, 0.5, data).unwrap();
    let want = std::f64::consts::PI * 400.0 * 10.0 / 3.0;
    let v = hf.volume_above(0.0);
    assert!((v - want).abs() / want < 5e-3, "{v} vs {want}");
}

#[test]
fn region_volumes_add_up_across_a_shared_edge() {
    let hf = random_field(30, 20, 77);
    let whole = hf.volume_above(-5.0);
    let left = hf
        .region_volume(
            Rect {
                x0: 0,
                z0: 0,
                w: 13,
                h: 20,
            },
            -5.0,
        )
        .unwrap();
    let right = hf
        .region_volume(
            Rect {
                x0: 12,
                z0: 0,
                w: 18,
                h: 20,
            },
            -5.0,
        )
        .unwrap();
    assert!(
        (left + right - whole).abs() < 1e-9 * whole,
        "{left} + {right} vs {whole}"
    );
    assert_eq!(
        hf.region_volume(
            Rect {
                x0: 3,
                z0: 3,
                w: 1,
                h: 9
            },
            -5.0
        )
        .unwrap(),
        0.0
    );
    assert!(
        hf.region_volume(
            Rect {
                x0: 20,
                z0: 0,
                w: 11,
                h: 2
            },
            0.0
        )
        .is_err()
    );
}

#[test]
fn region_reads_and_writes() {
    let mut hf = random_field(16, 12, 4);
    hf.take_dirty();
    let r = Rect {
        x0: 3,
        z0: 2,
        w: 5,
        h: 4,
    };
    let patch: Vec<f32> = (0..20).map(|i| i as f32 * 0.5).collect();
    let before = hf.clone();
    hf.write_region(r, &patch).unwrap();
    assert_eq!(hf.read_region(r).unwrap(), patch);
    assert_eq!(
        hf.get(3 + 4, 2 + 3),
        19.0 * 0.5,
        "row-major within the rect"
    );
    for z in 0..12 {
        for x in 0..16 {
            if !((3..8).contains(&x) && (2..6).contains(&z)) {
                assert_eq!(hf.get(x, z), before.get(x, z));
            }
        }
    }
    // The whole grid, and an empty rect, read and write fine.
    let all = hf.read_region(hf.full_rect()).unwrap();
    assert_eq!(all, hf.data());
    assert!(
        hf.read_region(Rect {
            x0: 16,
            z0: 12,
            w: 0,
            h: 0
        })
        .unwrap()
        .is_empty()
    );
    // Outside, partly outside, or overflowing rects are refused.
    for bad in [
        Rect {
            x0: 12,
            z0: 0,
            w: 5,
            h: 1,
        },
        Rect {
            x0: 0,
            z0: 11,
            w: 1,
            h: 2,
        },
        Rect {
            x0: usize::MAX - 1,
            z0: 0,
            w: 4,
            h: 1,
        },
    ] {
        assert!(matches!(
            hf.read_region(bad),
            Err(HeightfieldError::RegionOutside(..))
        ));
        let n = bad.w * bad.h;
        assert!(matches!(
            hf.write_region(bad, &vec![0.0; n]),
            Err(HeightfieldError::RegionOutside(..))
        ));
    }
    assert!(matches!(
        hf.write_region(r, &patch[..19]),
        Err(HeightfieldError::RegionLength {
            expected: 20,
            got: 19,
            ..
        })
    ));
    let mut inf = patch.clone();
    inf[7] = f32::INFINITY;
    assert!(matches!(
        hf.write_region(r, &inf),
        Err(HeightfieldError::NonFinite { x: 5, z: 3 })
    ));
}

#[test]
fn every_write_path_marks_the_right_rect() {
    let mut hf = Heightfield::new(64, 48, 1.0).unwrap();
    assert!(
        !hf.has_dirty(),
        "construction marks nothing: the first upload is whole"
    );
    // Reads mark nothing.
    let _ = hf
        .read_region(Rect {
            x0: 0,
            z0: 0,
            w: 10,
            h: 10,
        })
        .unwrap();
    let _ = hf.sample_bilinear(3.0, 3.0);
    let _ = hf.volume_above(0.0);
    assert!(!hf.has_dirty());

    hf.set(5, 7, 1.0);
    assert_eq!(
        hf.take_dirty(),
        vec![Rect {
            x0: 5,
            z0: 7,
            w: 1,
            h: 1
        }]
    );

    let r = Rect {
        x0: 10,
        z0: 4,
        w: 6,
        h: 3,
    };
    hf.write_region(r, &[2.0; 18]).unwrap();
    assert_eq!(hf.take_dirty(), vec![r]);

    let g = Rect {
        x0: 30,
        z0: 30,
        w: 8,
        h: 8,
    };
    hf.gaussian_3x3(g).unwrap();
    assert_eq!(hf.take_dirty(), vec![g]);
    hf.gaussian_3x3_border(g, 2).unwrap();
    assert_eq!(hf.take_dirty(), vec![g]);

    let _ = hf.data_mut();
    assert_eq!(hf.take_dirty(), vec![hf.full_rect()]);

    // Touching edits merge into their union; distant ones stay apart.
    hf.write_region(
        Rect {
            x0: 0,
            z0: 0,
            w: 4,
            h: 4,
        },
        &[0.0; 16],
    )
    .unwrap();
    hf.write_region(
        Rect {
            x0: 4,
            z0: 2,
            w: 3,
            h: 3,
        },
        &[0.0; 9],
    )
    .unwrap();
    hf.set(50, 40, 3.0);
    let mut dirty = hf.take_dirty();
    dirty.sort_by_key(|r| (r.x0, r.z0));
    assert_eq!(
        dirty,
        vec![
            Rect {
                x0: 0,
                z0: 0,
                w: 7,
                h: 5
            },
            Rect {
                x0: 50,
                z0: 40,
                w: 1,
                h: 1
            }
        ]
    );
    // A refused write marks nothing; a mark outside the grid is clipped to it.
    assert!(
        hf.write_region(
            Rect {
                x0: 60,
                z0: 0,
                w: 5,
                h: 1
            },
            &[0.0; 5]
        )
        .is_err()
    );
    assert!(!hf.has_dirty());
    hf.mark_dirty(Rect {
        x0: 60,
        z0: 45,
        w: 10,
        h: 10,
    });
    assert_eq!(
        hf.take_dirty(),
        vec![Rect {
            x0: 60,
            z0: 45,
            w: 4,
            h: 3
        }]
    );
    hf.mark_dirty(Rect {
        x0: 100,
        z0: 0,
        w: 10,
        h: 10,
    });
    assert!(!hf.has_dirty());
}

#[test]
fn a_crop_keeps_its_samples_where_they_lie_in_the_world() {
    let mut hf = random_field(40, 30, 5);
    hf.set_origin([-12.0, 7.5]);
    let rect = Rect {
        x0: 9,
        z0: 4,
        w: 13,
        h: 11,
    };
    let crop = hf.crop(rect).unwrap();
    assert_eq!((crop.width(), crop.depth()), (13, 11));
    assert_eq!(crop.origin(), hf.sample_to_world(9, 4));
    for z in 0..11 {
        for x in 0..13 {
            assert_eq!(
                crop.get(x, z).to_bits(),
                hf.get(x + 9, z + 4).to_bits(),
                "sample ({x}, {z})"
            );
            assert_eq!(crop.sample_to_world(x, z), hf.sample_to_world(x + 9, z + 4));
        }
    }
    // Outside the grid, or smaller than 2 x 2: refused.
    assert!(matches!(
        hf.crop(Rect {
            x0: 35,
            z0: 0,
            w: 10,
            h: 5
        }),
        Err(HeightfieldError::RegionOutside(..))
    ));
    assert!(
        hf.crop(Rect {
            x0: 0,
            z0: 0,
            w: 1,
            h: 5
        })
        .is_err()
    );
}
