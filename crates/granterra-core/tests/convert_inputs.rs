//! Conversion inputs and outputs without settling: bad inputs are typed errors (no panic),
//! chunk byte sizes add up, the stacking is seeded and matches its calibration, the CPU depth
//! render draws true sphere depth.

mod convert_support;

use convert_support::*;
use glam::Vec3;
use granterra_core::convert::calibration::Calibration;
use granterra_core::convert::*;
use granterra_core::granular::{CpuBackend, GranularBackend, Material, UploadChunk};

fn bad_param(r: Result<impl std::fmt::Debug, ConvertError>, field: &str) {
    match r {
        Err(ConvertError::InvalidParameter { field: f, .. }) => assert_eq!(f, field),
        other => panic!("expected InvalidParameter({field}), got {other:?}"),
    }
}

#[test]
fn bad_patches_are_refused_naming_the_input() {
    let hf = heightfield(21, 1.0, |_, _| 3.0);
    let o = ToGranulesOptions::default();
    let base = test_spec();
    let with = |f: &dyn Fn(&mut PatchSpec)| {
        let mut s = base;
        f(&mut s);
        s
    };
    bad_param(
        to_granules(&hf, &with(&|s| s.size_m = 0.0), &o),
        "patch.size_m",
    );
    bad_param(
        to_granules(&hf, &with(&|s| s.size_m = f32::NAN), &o),
        "patch.size_m",
    );
    bad_param(
        to_granules(&hf, &with(&|s| s.particle_scale_m = 0.0), &o),
        "patch.particle_scale_m",
    );
    bad_param(
        to_granules(&hf, &with(&|s| s.particle_scale_m = f32::NAN), &o),
        "patch.particle_scale_m",
    );
    bad_param(
        to_granules(&hf, &with(&|s| s.particle_scale_m = -0.1), &o),
        "patch.particle_scale_m",
    );
    bad_param(
        to_granules(&hf, &with(&|s| s.depth_m = 0.0), &o),
        "patch.depth_m",
    );
    bad_param(
        to_granules(&hf, &with(&|s| s.center_m[1] = f32::INFINITY), &o),
        "patch.center_m[1]",
    );
    bad_param(
        to_granules(&hf, &with(&|s| s.particle_scale_m = 8.0), &o),
        "patch.size_m",
    );
    for centre in [[2.0, 10.0], [10.0, 18.0], [-50.0, -50.0]] {
        let r = to_granules(&hf, &with(&|s| s.center_m = centre), &o);
        assert!(
            matches!(r, Err(ConvertError::RegionOutside { .. })),
            "{r:?}"
        );
        let msg = r.unwrap_err().to_string();
        assert!(msg.contains("outside the heightfield"), "{msg}");
    }
    let tiny = ToGranulesOptions {
        max_granules: 100,
        ..Default::default()
    };
    assert!(matches!(
        to_granules(&hf, &base, &tiny),
        Err(ConvertError::TooManyGranules { limit: 100, .. })
    ));
    let no_chunk = ToGranulesOptions {
        chunk_bytes: 8,
        ..Default::default()
    };
    bad_param(to_granules(&hf, &base, &no_chunk), "options.chunk_bytes");
    // A patch narrower than a heightfield cell holds no sample to write back.
    let narrow = PatchSpec {
        center_m: [10.5, 10.5],
        size_m: 0.6,
        particle_scale_m: 0.1,
        depth_m: 0.5,
    };
    assert!(matches!(
        narrow.rect(&hf),
        Err(ConvertError::NoSamples { .. })
    ));
}

#[test]
fn bad_depth_renders_and_splices_are_refused_and_write_nothing() {
    let mut hf = heightfield(21, 1.0, |_, _| 3.0);
    hf.take_dirty();
    let spec = test_spec();
    let p = vec![Vec3::new(10.0, 3.0, 10.0)];
    let zero = ToHeightfieldOptions {
        resolution: [0, 1024],
        ..Default::default()
    };
    bad_param(
        to_heightfield(&mut hf, &spec, &p, 0.125, &zero),
        "resolution[0]",
    );
    bad_param(
        to_heightfield(&mut hf, &spec, &p, 0.0, &Default::default()),
        "radius_m",
    );
    bad_param(
        to_heightfield(&mut hf, &spec, &p, f32::NAN, &Default::default()),
        "radius_m",
    );
    let nan = vec![Vec3::new(10.0, 3.0, 10.0), Vec3::new(f32::NAN, 0.0, 0.0)];
    assert!(matches!(
        to_heightfield(&mut hf, &spec, &nan, 0.125, &Default::default()),
        Err(ConvertError::NonFiniteParticle { index: 1 })
    ));
    let outside = PatchSpec {
        center_m: [30.0, 10.0],
        ..spec
    };
    assert!(matches!(
        to_heightfield(&mut hf, &outside, &p, 0.125, &Default::default()),
        Err(ConvertError::RegionOutside { .. })
    ));
    let cam = camera_for_patch(&hf, &spec, &p, 0.125).unwrap();
    let mut img = depth_render(&p, 0.125, &cam, 64, 64).unwrap();
    img.depth.pop();
    assert!(matches!(
        splice_depth(&mut hf, &spec, &img, &Default::default()),
        Err(ConvertError::DepthImageSize { got: 4095, .. })
    ));
    let flipped = OrthoCamera {
        far: cam.near - 1.0,
        ..cam
    };
    bad_param(
        depth_render(&p, 0.125, &flipped, 64, 64),
        "camera.far - near",
    );
    assert!(!hf.has_dirty(), "refused conversions write nothing");
    assert!(hf.data().iter().all(|&h| h == 3.0));
}

#[test]
fn chunks_add_up_and_upload_in_order() {
    let hf = heightfield(21, 1.0, |_, _| 3.0);
    let opts = ToGranulesOptions {
        chunk_bytes: 10_000,
        ..Default::default()
    };
    let patch = to_granules(&hf, &test_spec(), &opts).unwrap();
    let per = 10_000 / GRANULE_RECORD_BYTES;
    assert_eq!(GRANULE_RECORD_BYTES, 32);
    assert!(patch.chunks.len() > 5);
    assert_eq!(
        patch.chunks.iter().map(GranuleChunk::bytes).sum::<usize>(),
        patch.total_bytes()
    );
    assert_eq!(patch.records().count(), patch.granules());
    assert_eq!(patch.granules() * GRANULE_RECORD_BYTES, patch.total_bytes());
    for c in &patch.chunks[..patch.chunks.len() - 1] {
        assert_eq!(c.granules.len(), per);
        assert!(c.bytes() <= 10_000);
        assert_eq!(c.as_bytes().len(), c.bytes());
    }
    // Frozen ring and base first, then the live granules.
    let flags: Vec<bool> = patch.records().map(|r| r.frozen != 0).collect();
    assert_eq!(flags.iter().filter(|&&f| f).count(), patch.frozen);
    assert!(
        flags.windows(2).all(|w| w[0] || !w[1]),
        "frozen granules come first"
    );
    // The chunks upload through the backend trait, one per call.
    let mut be = CpuBackend::new();
    be.allocate(patch.sim_config(Material::default())).unwrap();
    for c in &patch.chunks {
        be.upload(&UploadChunk::from(c)).unwrap();
    }
    assert_eq!(be.stats().bodies, patch.granules());
    assert_eq!(be.stats().particles, patch.particles());
    // Live granules start clear of the bedrock.
    let sim = be.sim().unwrap();
    let pos = &sim.state().particles.position;
    let frozen = &sim.state().bodies.frozen;
    let body = &sim.state().particles.body;
    for i in 0..pos.len() {
        if frozen[body[i] as usize] {
            continue;
        }
        let x = pos[i].truncate();
        let (h, _, _) = patch.bedrock.sample(x.x, x.z).unwrap();
        assert!(x.y - h > 0.5 - 0.05, "particle {i} in the bedrock");
    }
}

/// No live granule starts inside another (the sim starts without a pop); frozen granules may
/// touch one another, their contacts move nothing.
#[test]
fn no_granule_starts_inside_another() {
    let hf = heightfield(21, 1.0, |_, _| 3.0);
    let patch = to_granules(&hf, &test_spec(), &Default::default()).unwrap();
    let mut be = CpuBackend::new();
    be.allocate(patch.sim_config(Material::default())).unwrap();
    for c in &patch.chunks {
        be.upload(&c.to_upload()).unwrap();
    }
    let st = be.sim().unwrap().state();
    let (pos, body) = (&st.particles.position, &st.particles.body);
    let frozen = &st.bodies.frozen;
    let mut touching = std::collections::BTreeSet::new();
    for i in 0..pos.len() {
        if frozen[body[i] as usize] {
            continue; // frozen granules touching one another move nothing
        }
        for j in 0..pos.len() {
            if body[i] != body[j] && pos[i].truncate().distance(pos[j].truncate()) < 0.999 {
                touching.insert(body[i]);
            }
        }
    }
    assert!(
        touching.is_empty(),
        "{} of {} granules start overlapping",
        touching.len(),
        patch.granules()
    );
}

#[test]
fn stacking_is_seeded_and_holds_the_calibrated_volume() {
    let hf = heightfield(21, 1.0, |_, _| 3.0);
    let spec = test_spec();
    let a = to_granules(&hf, &spec, &Default::default()).unwrap();
    let b = to_granules(&hf, &spec, &Default::default()).unwrap();
    assert_eq!(a.chunks, b.chunks, "same seed, same granules");
    let c = to_granules(
        &hf,
        &spec,
        &ToGranulesOptions {
            seed: 7,
            ..Default::default()
        },
    )
    .unwrap();
    assert_ne!(a.chunks, c.chunks, "another seed, other orientations");
    assert_eq!(a.live, c.live);
    // Live plus frozen-base granules inside the patch hold the column share of the sand.
    let cal = Calibration::default();
    let per_column = cal.granules_per_column(spec.depth_m / spec.particle_scale_m);
    let cols = (a.columns[0] * a.columns[1]) as f32;
    let inside = a
        .records()
        .filter(|r| {
            let w = a.frame.to_world(Vec3::from(r.position));
            let (lo, hi) = (spec.min_m(), spec.max_m());
            w.x > lo[0] && w.x < hi[0] && w.z > lo[1] && w.z < hi[1]
        })
        .count() as f32;
    assert!(
        (inside - per_column * cols).abs() <= a.columns[0] as f32 + 1.0,
        "{inside} vs {}",
        per_column * cols
    );
    // The top granules have random orientations, the ones below the reference one.
    let tilted = a
        .records()
        .filter(|r| r.frozen == 0 && r.orientation != [0.0, 0.0, 0.0, 1.0])
        .count();
    assert!(
        tilted as f32 > 0.9 * cols,
        "{tilted} random tops of {cols} columns"
    );
}

#[test]
fn depth_render_writes_true_sphere_depth() {
    let cam = OrthoCamera {
        min_xz: [0.0, 0.0],
        max_xz: [4.0, 4.0],
        y_camera: 10.0,
        near: 1.0,
        far: 11.0,
    };
    let r = 0.5;
    // Two overlapping spheres: the higher surface wins where both cover a pixel.
    let p = [Vec3::new(2.0, 3.0, 2.0), Vec3::new(2.4, 2.8, 2.0)];
    let img = depth_render(&p, r, &cam, 64, 64).unwrap();
    let px = 4.0 / 64.0;
    let mut checked = 0;
    for j in 0..64u32 {
        for i in 0..64u32 {
            let (x, z) = ((i as f32 + 0.5) * px, (j as f32 + 0.5) * px);
            let top = |c: Vec3| {
                let d2 = (x - c.x).powi(2) + (z - c.z).powi(2);
                (d2 <= r * r).then(|| c.y + (r * r - d2).sqrt())
            };
            let want = match (top(p[0]), top(p[1])) {
                (Some(a), Some(b)) => Some(a.max(b)),
                (a, b) => a.or(b),
            };
            match (img.height_at(i, j), want) {
                (Some(h), Some(w)) => {
                    assert!((h - w).abs() < 1e-5, "pixel ({i}, {j}): {h} vs {w}");
                    checked += 1;
                }
                (None, None) => {}
                (got, want) => panic!("pixel ({i}, {j}): {got:?} vs {want:?}"),
            }
        }
    }
    assert!(checked > 300, "{checked} pixels covered");
    // The paper's formula inverts the depth.
    for h in [1.0f32, 3.0, 8.5] {
        assert!((height_from_depth(&cam, cam.depth_of(h)) - h).abs() < 1e-5);
    }
}
