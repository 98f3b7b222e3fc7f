//! Seeded terrain generators: determinism, seed sensitivity, shapes, spec parsing and
//! validation, and the committed `assets/terrain/dunes16.png`.

use std::path::PathBuf;

use granterra_core::heightfield::{
    GeneratorKind, GeneratorSpec, Heightfield, HeightfieldError, LoadOptions, NoiseKind, generate,
    io::quantise_u16, load, save_png16,
};

const KINDS: [GeneratorKind; 5] = [
    GeneratorKind::Fbm,
    GeneratorKind::Dunes,
    GeneratorKind::Ridges,
    GeneratorKind::Slope,
    GeneratorKind::Flat,
];

fn spec(kind: GeneratorKind, seed: u64) -> GeneratorSpec {
    GeneratorSpec {
        kind,
        size: [96, 80],
        seed,
        ..GeneratorSpec::default()
    }
}

fn bits(hf: &Heightfield) -> Vec<u32> {
    hf.data().iter().map(|h| h.to_bits()).collect()
}

fn range(hf: &Heightfield) -> (f32, f32) {
    hf.data()
        .iter()
        .fold((f32::MAX, f32::MIN), |(lo, hi), &h| (lo.min(h), hi.max(h)))
}

#[test]
fn generators_are_deterministic_and_seed_sensitive() {
    for kind in KINDS {
        for noise in [NoiseKind::Gradient, NoiseKind::Value] {
            let mut s = spec(kind, 42);
            s.noise = noise;
            if matches!(kind, GeneratorKind::Slope | GeneratorKind::Flat) {
                s.noise_m = Some(0.5);
            }
            let a = generate(&s).unwrap();
            let b = generate(&s).unwrap();
            assert_eq!(bits(&a), bits(&b), "{kind:?} is not deterministic");
            assert_eq!((a.width(), a.depth(), a.cell_size()), (96, 80, 1.0));
            let other = generate(&GeneratorSpec {
                seed: 43,
                ..s.clone()
            })
            .unwrap();
            let differ = a
                .data()
                .iter()
                .zip(other.data())
                .filter(|(x, y)| x != y)
                .count();
            assert!(
                differ > a.data().len() / 2,
                "{kind:?}: seed changes only {differ} samples"
            );
            let (lo, hi) = range(&a);
            assert!(hi - lo > 0.1, "{kind:?} {noise:?} is flat: {lo}..{hi}");
        }
    }
    // Flat without noise is exactly the base height.
    let flat = generate(&GeneratorSpec {
        base_m: 3.5,
        ..spec(GeneratorKind::Flat, 1)
    })
    .unwrap();
    assert!(flat.data().iter().all(|&h| h == 3.5));
}

#[test]
fn fbm_and_ridges_span_base_to_base_plus_amplitude() {
    for kind in [GeneratorKind::Fbm, GeneratorKind::Ridges] {
        let s = GeneratorSpec {
            size: [256, 256],
            amplitude_m: 30.0,
            base_m: -10.0,
            ..spec(kind, 5)
        };
        let hf = generate(&s).unwrap();
        let (lo, hi) = range(&hf);
        assert!(lo >= -10.0 && hi <= 20.0, "{kind:?}: {lo}..{hi}");
        assert!(
            hi - lo > 10.0,
            "{kind:?} uses too little of its range: {lo}..{hi}"
        );
        // More octaves add finer detail: the curvature (second differences) grows.
        let curvature = |o: u32| {
            let hf = generate(&GeneratorSpec {
                octaves: o,
                ..s.clone()
            })
            .unwrap();
            hf.data()
                .chunks_exact(256)
                .flat_map(|row| row.windows(3))
                .map(|w| f64::from(w[2] - 2.0 * w[1] + w[0]).abs())
                .sum::<f64>()
        };
        let (fine, coarse) = (curvature(6), curvature(1));
        assert!(fine > 3.0 * coarse, "{kind:?}: {fine} vs {coarse}");
    }
}

#[test]
fn slope_is_a_plane_of_the_given_angle() {
    for (angle, dir) in [(30.0f32, 0.0f32), (12.0, 90.0), (45.0, 225.0)] {
        let s = GeneratorSpec {
            angle_deg: angle,
            direction_deg: dir,
            base_m: 2.0,
            cell_size_m: 0.5,
            ..spec(GeneratorKind::Slope, 0)
        };
        let hf = generate(&s).unwrap();
        let (lo, _) = range(&hf);
        assert!((lo - 2.0).abs() < 1e-4, "lowest point at base_m, got {lo}");
        let tan = f64::from(angle).to_radians().tan();
        let (sn, cs) = f64::from(dir).to_radians().sin_cos();
        for (wx, wz) in [(10.0, 10.0), (30.3, 7.7), (45.0, 35.0)] {
            let [gx, gz] = hf.gradient_at(wx, wz);
            // Descending towards `direction_deg`.
            assert!(
                (f64::from(gx) + tan * cs).abs() < 1e-3,
                "{angle} {dir}: {gx}"
            );
            assert!(
                (f64::from(gz) + tan * sn).abs() < 1e-3,
                "{angle} {dir}: {gz}"
            );
        }
    }
}

#[test]
fn dunes_have_gentle_stoss_sides_and_steep_slip_faces() {
    let s = GeneratorSpec {
        size: [400, 64],
        amplitude_m: 6.0,
        wavelength_m: 40.0,
        slip_fraction: 0.25,
        meander: 0.0,
        noise_m: Some(0.0),
        direction_deg: 0.0,
        ..spec(GeneratorKind::Dunes, 9)
    };
    let hf = generate(&s).unwrap();
    let (mut up, mut down) = (0.0f32, 0.0f32);
    let mut crests = 0;
    for z in [5, 30, 60] {
        for x in 1..399 {
            let d = hf.get(x, z) - hf.get(x - 1, z);
            up = up.max(d);
            down = down.max(-d);
            crests +=
                usize::from(hf.get(x, z) > hf.get(x - 1, z) && hf.get(x, z) >= hf.get(x + 1, z));
        }
    }
    // Downwind (+x) faces are about (1 - s) / s = 3 times steeper than upwind ones.
    assert!(down > 2.0 * up, "slip {down} vs stoss {up}");
    // 400 m at 40 m wavelength: about 10 crests per row.
    assert!((27..=33).contains(&crests), "{crests} crests in three rows");
    let (lo, hi) = range(&hf);
    assert!(lo >= 0.0 && hi <= 6.0 && hi > 4.0, "{lo}..{hi}");
}

#[test]
fn specs_deserialise_from_toml_with_defaults() {
    let s: GeneratorSpec = toml::from_str(
        "kind = \"dunes\"\nsize = [64, 32]\nseed = 3\namplitude_m = 5.0\nnoise = \"value\"",
    )
    .unwrap();
    assert_eq!(
        s,
        GeneratorSpec {
            kind: GeneratorKind::Dunes,
            size: [64, 32],
            seed: 3,
            amplitude_m: 5.0,
            noise: NoiseKind::Value,
            ..GeneratorSpec::default()
        }
    );
    let empty: GeneratorSpec = toml::from_str("").unwrap();
    assert_eq!(empty, GeneratorSpec::default());
    let hf = generate(&s).unwrap();
    assert_eq!((hf.width(), hf.depth()), (64, 32));

    let unknown = toml::from_str::<GeneratorSpec>("kind = \"fbm\"\noctavs = 3").unwrap_err();
    assert!(unknown.to_string().contains("octavs"), "{unknown}");
    let bad_kind = toml::from_str::<GeneratorSpec>("kind = \"mountains\"").unwrap_err();
    assert!(bad_kind.to_string().contains("mountains"), "{bad_kind}");
    let bad_type = toml::from_str::<GeneratorSpec>("seed = \"seven\"").unwrap_err();
    assert!(bad_type.to_string().contains("seed"), "{bad_type}");
}

#[test]
fn invalid_specs_name_the_field() {
    let cases: Vec<(&str, GeneratorSpec)> = vec![
        (
            "size",
            GeneratorSpec {
                size: [1, 1],
                ..GeneratorSpec::default()
            },
        ),
        (
            "size",
            GeneratorSpec {
                size: [0, 64],
                ..GeneratorSpec::default()
            },
        ),
        (
            "size",
            GeneratorSpec {
                size: [100_000, 100_000],
                ..GeneratorSpec::default()
            },
        ),
        (
            "cell_size_m",
            GeneratorSpec {
                cell_size_m: -1.0,
                ..GeneratorSpec::default()
            },
        ),
        (
            "amplitude_m",
            GeneratorSpec {
                amplitude_m: f32::NAN,
                ..GeneratorSpec::default()
            },
        ),
        (
            "octaves",
            GeneratorSpec {
                octaves: 0,
                ..GeneratorSpec::default()
            },
        ),
        (
            "octaves",
            GeneratorSpec {
                octaves: 40,
                ..GeneratorSpec::default()
            },
        ),
        (
            "gain",
            GeneratorSpec {
                gain: 1.5,
                ..GeneratorSpec::default()
            },
        ),
        (
            "lacunarity",
            GeneratorSpec {
                lacunarity: 0.5,
                ..GeneratorSpec::default()
            },
        ),
        (
            "wavelength_m",
            GeneratorSpec {
                wavelength_m: 0.0,
                ..GeneratorSpec::default()
            },
        ),
        (
            "angle_deg",
            GeneratorSpec {
                angle_deg: 90.0,
                ..GeneratorSpec::default()
            },
        ),
        (
            "slip_fraction",
            GeneratorSpec {
                slip_fraction: 1.0,
                ..GeneratorSpec::default()
            },
        ),
        (
            "noise_m",
            GeneratorSpec {
                noise_m: Some(-1.0),
                ..GeneratorSpec::default()
            },
        ),
        (
            "direction_deg",
            GeneratorSpec {
                direction_deg: f32::INFINITY,
                ..GeneratorSpec::default()
            },
        ),
    ];
    for (want, s) in cases {
        match generate(&s) {
            Err(e @ HeightfieldError::InvalidOption { field, .. }) => {
                assert_eq!(field, want);
                assert!(e.to_string().contains(want) && !e.to_string().contains('\n'));
            }
            other => panic!("{want}: expected an invalid option, got {other:?}"),
        }
    }
}

/// The spec that made `assets/terrain/dunes16.png` (load it with `height_range_m = [0, 8]`).
fn dunes16_spec() -> GeneratorSpec {
    GeneratorSpec {
        kind: GeneratorKind::Dunes,
        size: [256, 256],
        cell_size_m: 1.0,
        seed: 7,
        amplitude_m: 6.0,
        base_m: 1.0,
        wavelength_m: 48.0,
        direction_deg: 30.0,
        ..GeneratorSpec::default()
    }
}

/// Height range `assets/terrain/dunes16.png` was written with.
const DUNES16_RANGE: [f32; 2] = [0.0, 8.0];

/// The committed dune terrain is exactly what the generator makes. Set `GRANTERRA_BLESS=1`
/// to rewrite it after a deliberate change of the generator.
#[test]
fn committed_dunes16_matches_the_generator() {
    let path = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../assets/terrain/dunes16.png");
    let hf = generate(&dunes16_spec()).unwrap();
    let (lo, hi) = range(&hf);
    assert!(
        lo >= DUNES16_RANGE[0] && hi <= DUNES16_RANGE[1],
        "{lo}..{hi} leaves the range"
    );
    if std::env::var_os("GRANTERRA_BLESS").is_some() {
        save_png16(&hf, &path, DUNES16_RANGE).unwrap();
    }
    let img = image::open(&path).expect("assets/terrain/dunes16.png is readable");
    let img = img.as_luma16().expect("dunes16.png is 16-bit greyscale");
    assert_eq!(img.dimensions(), (256, 256));
    let want: Vec<u16> = hf
        .data()
        .iter()
        .map(|&h| quantise_u16(h, DUNES16_RANGE))
        .collect();
    let differ = img
        .as_raw()
        .iter()
        .zip(&want)
        .filter(|(a, b)| a != b)
        .count();
    assert_eq!(
        differ, 0,
        "{differ} samples differ; rerun with GRANTERRA_BLESS=1 if intended"
    );
    // It loads back through the public loader with its documented range.
    let opts = LoadOptions {
        height_range_m: DUNES16_RANGE,
        ..LoadOptions::default()
    };
    let loaded = load(&path, &opts).unwrap();
    for (a, b) in loaded.data().iter().zip(hf.data()) {
        assert!((a - b).abs() <= 8.0 / 65535.0);
    }
}
