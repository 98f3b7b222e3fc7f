//! Particle files of the convert verbs: PLY and .npy written and read back exactly, ASCII PLY
//! read, and bad files refused with errors naming the file.

use std::path::PathBuf;

use granterra_core::convert::{
    ParticleFileError, ParticleSet, PatchSpec, ToGranulesOptions, read_particles, to_granules,
    write_particles,
};
use granterra_core::heightfield::Heightfield;

fn temp(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("granterra-particles-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    dir.join(name)
}

fn patch_set() -> ParticleSet {
    let hf = Heightfield::from_vec(
        9,
        9,
        1.0,
        (0..81).map(|i| 2.0 + 0.1 * (i % 9) as f32).collect(),
    )
    .unwrap();
    let spec = PatchSpec {
        center_m: [4.0, 4.0],
        size_m: 4.0,
        particle_scale_m: 0.25,
        depth_m: 1.0,
    };
    let patch = to_granules(&hf, &spec, &ToGranulesOptions::default()).unwrap();
    ParticleSet::from_patch(&patch)
}

#[test]
fn ply_and_npy_round_trip_exactly() {
    let set = patch_set();
    assert_eq!(set.len() % 4, 0);
    assert!(set.frozen.iter().any(|&f| f) && set.frozen.iter().any(|&f| !f));
    let ply = temp("a.ply");
    write_particles(&ply, &set, 4).unwrap();
    let back = read_particles(&ply).unwrap();
    assert_eq!(
        back, set,
        "PLY keeps positions, bodies, flags, diameter and patch"
    );
    let npy = temp("a.npy");
    write_particles(&npy, &set, 4).unwrap();
    let back = read_particles(&npy).unwrap();
    assert_eq!(back.positions, set.positions);
    assert_eq!(back.frozen, set.frozen);
    write_particles(&npy, &set, 3).unwrap();
    let back = read_particles(&npy).unwrap();
    assert_eq!(back.positions, set.positions);
    assert!(back.frozen.iter().all(|&f| !f));
}

#[test]
fn ascii_ply_with_extra_properties_is_read() {
    let p = temp("ascii.ply");
    std::fs::write(
        &p,
        "ply\nformat ascii 1.0\ncomment particle_diameter_m 0.5\nelement vertex 2\n\
         property double x\nproperty float nx\nproperty double y\nproperty double z\n\
         property uchar frozen\nelement face 0\nproperty list uchar int vertex_indices\n\
         end_header\n1 9 2 3 1\n-4 9 5.5 6 0\n",
    )
    .unwrap();
    let s = read_particles(&p).unwrap();
    assert_eq!(s.positions, vec![[1.0, 2.0, 3.0], [-4.0, 5.5, 6.0]]);
    assert_eq!(s.frozen, vec![true, false]);
    assert_eq!(s.diameter_m, Some(0.5));
}

#[test]
fn bad_files_name_the_file() {
    let cases: [(&str, &[u8], &str); 5] = [
        ("nomagic.ply", b"plx\n", "magic"),
        (
            "short.ply",
            b"ply\nformat binary_little_endian 1.0\nelement vertex 5\nproperty float x\nproperty float y\nproperty float z\nend_header\nabc",
            "truncated",
        ),
        (
            "big.ply",
            b"ply\nformat binary_big_endian 1.0\nelement vertex 1\nend_header\n",
            "binary_big_endian",
        ),
        (
            "noz.ply",
            b"ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\nproperty float y\nend_header\n1 2\n",
            "x, y or z",
        ),
        ("empty.npy", b"", "short"),
    ];
    for (name, bytes, what) in cases {
        let p = temp(name);
        std::fs::write(&p, bytes).unwrap();
        let e = read_particles(&p).unwrap_err().to_string();
        assert!(e.contains(name) && e.contains(what), "{name}: {e}");
    }
    let e = read_particles(&temp("x.txt")).unwrap_err();
    assert!(
        matches!(e, ParticleFileError::UnknownExtension { .. }),
        "{e}"
    );
    let mut set = patch_set();
    set.positions[3][1] = f32::NAN;
    let p = temp("nan.ply");
    let e = write_particles(&p, &set, 4).unwrap_err().to_string();
    assert!(e.contains("nan.ply") && e.contains("particle 3"), "{e}");
    assert!(!p.exists(), "nothing written");
}
