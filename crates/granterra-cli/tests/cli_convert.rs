//! `granterra convert ...` and `granterra bench convert` end to end through the binary: the
//! files written, a heightmap -> particles -> heightmap round trip, the GPU depth pass against
//! the CPU one, bad inputs as one line naming the file, and the no-overwrite rule.

use std::path::{Path, PathBuf};

use granterra_core::convert::read_particles;
use granterra_core::heightfield::{self, Heightfield, LoadOptions};

mod common;
use common::*;

/// A fresh folder for one test.
fn temp_dir(name: &str) -> PathBuf {
    fresh_dir("cli-convert", name)
}

fn assets() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../../assets/models")
}

/// A 12 x 12 heightmap of 1 m cells, gently sloped (5 degrees along x), as `.npy`.
fn write_terrain(dir: &Path) -> (PathBuf, Heightfield) {
    let t = 5f32.to_radians().tan();
    let data: Vec<f32> = (0..144).map(|i| 2.0 + t * (i % 12) as f32).collect();
    let hf = Heightfield::from_vec(12, 12, 1.0, data).unwrap();
    let path = dir.join("terrain.npy");
    heightfield::save_npy(&hf, &path).unwrap();
    (path, hf)
}

/// Patch flags of the tests: a 6 m square in the middle, 0.25 m particles, 1 m deep.
const PATCH: [&str; 6] = [
    "--region",
    "1,1,7,7",
    "--particle-scale",
    "0.25",
    "--depth",
    "1",
];

fn args<'a>(head: &[&'a str], tail: &[&'a str]) -> Vec<&'a str> {
    head.iter().chain(tail).copied().collect()
}

#[test]
fn heightmap_round_trip_through_the_cli_keeps_the_heights() {
    let dir = temp_dir("roundtrip");
    let (_, hf0) = write_terrain(&dir);
    let out = ok(&run(
        &args(
            &[
                "convert",
                "heightmap-to-particles",
                "terrain.npy",
                "--out",
                "settled.ply",
                "--settle-frames",
                "100",
            ],
            &PATCH,
        ),
        &dir,
    ));
    assert!(out.contains("granules"), "{out}");
    let set = read_particles(&dir.join("settled.ply")).unwrap();
    assert_eq!(set.diameter_m, Some(0.25));
    let patch = set.patch.expect("the patch recorded in the PLY");
    assert_eq!(patch.center_m, [4.0, 4.0]);
    assert_eq!(patch.size_m, 6.0);
    assert!(set.len() > 2000 && set.len() % 4 == 0, "{}", set.len());
    assert!(set.frozen.iter().any(|&f| f) && set.frozen.iter().any(|&f| !f));
    // The body ids group the particles four by four (granules).
    assert!(set.body.chunks(4).all(|c| c.iter().all(|&b| b == c[0])));

    // Back into the heightmap; the patch and the scale come from the PLY's comments.
    let out = ok(&run(
        &[
            "convert",
            "particles-to-heightmap",
            "settled.ply",
            "--heightmap",
            "terrain.npy",
            "--out",
            "back.npy",
        ],
        &dir,
    ));
    assert!(out.contains("replaced"), "{out}");
    let hf1 = heightfield::load(&dir.join("back.npy"), &LoadOptions::default()).unwrap();
    let (mut s2, mut n, mut changed) = (0.0f64, 0, 0);
    for z in 1..8 {
        for x in 1..8 {
            let d = f64::from(hf1.get(x, z) - hf0.get(x, z));
            s2 += d * d;
            n += 1;
            changed += usize::from(d != 0.0);
        }
    }
    let rms_d = (s2 / n as f64).sqrt() / 0.25;
    println!("CLI round trip: {rms_d:.3} diameters RMS over {n} samples");
    assert!(changed > n / 2, "the patch was not spliced in");
    assert!(rms_d <= 0.15, "round trip RMS {rms_d:.3} diameters");
    // Samples beyond the patch and its one-sample border blend are untouched.
    for (x, z) in [(10, 10), (4, 10), (10, 4), (11, 0)] {
        assert_eq!(hf1.get(x, z), hf0.get(x, z), "sample ({x}, {z})");
    }
}

#[test]
fn smoothing_heights_rounds_the_relief_off_and_change_keeps_it() {
    let dir = temp_dir("smoothing");
    // Flat at 2 m with one sample 0.5 m high inside the patch.
    let mut data = vec![2.0f32; 144];
    data[4 * 12 + 4] = 2.5;
    let hf0 = Heightfield::from_vec(12, 12, 1.0, data).unwrap();
    heightfield::save_npy(&hf0, &dir.join("bump.npy")).unwrap();
    ok(&run(
        &args(
            &[
                "convert",
                "heightmap-to-particles",
                "bump.npy",
                "--out",
                "bed.ply",
                "--settle-frames",
                "10",
            ],
            &PATCH,
        ),
        &dir,
    ));
    for (mode, out) in [("change", "change.npy"), ("heights", "heights.npy")] {
        ok(&run(
            &[
                "convert",
                "particles-to-heightmap",
                "bed.ply",
                "--heightmap",
                "bump.npy",
                "--smoothing",
                mode,
                "--out",
                out,
            ],
            &dir,
        ));
    }
    let load = |f: &str| heightfield::load(&dir.join(f), &LoadOptions::default()).unwrap();
    let (change, heights) = (load("change.npy"), load("heights.npy"));
    // The filters are linear: the two differ by what the paper's smoothing does to the
    // terrain itself, G(h0) - h0: the bump loses 1 - 4/16 of its 0.5 m, a flat sample beyond
    // the two filters' reach (three samples) nothing.
    let d_peak = heights.get(4, 4) - change.get(4, 4);
    assert!((d_peak + 0.375).abs() < 2e-3, "at the bump: {d_peak} m");
    for (x, z) in [(1, 6), (7, 2), (7, 7)] {
        let d_flat = heights.get(x, z) - change.get(x, z);
        assert!(d_flat.abs() < 1e-4, "on the flat at ({x}, {z}): {d_flat} m");
    }
    let bad = run(
        &[
            "convert",
            "particles-to-heightmap",
            "bed.ply",
            "--heightmap",
            "bump.npy",
            "--smoothing",
            "blur",
            "--out",
            "x.npy",
        ],
        &dir,
    );
    assert!(!bad.status.success());
    assert!(!dir.join("x.npy").exists());
}

#[test]
fn npy_outputs_have_the_documented_shapes_and_gpu_matches_cpu() {
    let dir = temp_dir("npy");
    write_terrain(&dir);
    ok(&run(
        &args(
            &[
                "convert",
                "heightmap-to-particles",
                "terrain.npy",
                "--out",
                "p4.npy",
            ],
            &PATCH,
        ),
        &dir,
    ));
    ok(&run(
        &args(
            &[
                "convert",
                "heightmap-to-particles",
                "terrain.npy",
                "--out",
                "p.ply",
            ],
            &PATCH,
        ),
        &dir,
    ));
    ok(&run(
        &args(
            &[
                "convert",
                "heightmap-to-particles",
                "terrain.npy",
                "--out",
                "p3.npy",
                "--npy-columns",
                "3",
            ],
            &PATCH,
        ),
        &dir,
    ));
    let p4 = read_particles(&dir.join("p4.npy")).unwrap();
    let p3 = read_particles(&dir.join("p3.npy")).unwrap();
    let ply = read_particles(&dir.join("p.ply")).unwrap();
    assert_eq!(p4.positions, ply.positions, "same seed, same particles");
    assert_eq!(p4.frozen, ply.frozen, "the 4th column is the frozen flag");
    assert_eq!(p3.positions, ply.positions);
    assert!(p3.frozen.iter().all(|&f| !f));
    // numpy's header: shape (N, 4) and (N, 3), float32.
    let head = std::fs::read(dir.join("p4.npy")).unwrap();
    let head = String::from_utf8_lossy(&head[..128]);
    assert!(
        head.contains(&format!("'shape': ({}, 4)", ply.len())),
        "{head}"
    );
    assert!(head.contains("'descr': '<f4'"), "{head}");

    // The CPU and GPU depth renders give the same heightmap (within 0.02 diameters).
    let base = [
        "convert",
        "particles-to-heightmap",
        "p4.npy",
        "--heightmap",
        "terrain.npy",
        "--resolution",
        "256",
    ];
    ok(&run(
        &args(&base, &[&PATCH[..], &["--out", "cpu.tif"]].concat()),
        &dir,
    ));
    let gpu = run(
        &args(
            &base,
            &[&PATCH[..], &["--out", "gpu.tif", "--backend", "gpu"]].concat(),
        ),
        &dir,
    );
    if !gpu.status.success() && stderr(&gpu).contains("no GPU adapter found") {
        assert_ne!(
            std::env::var("GRANTERRA_REQUIRE_GPU").as_deref(),
            Ok("1"),
            "GRANTERRA_REQUIRE_GPU=1 but no adapter"
        );
        eprintln!("skipping the GPU half: no adapter");
        return;
    }
    let out = ok(&gpu);
    assert!(!out.contains("on the CPU"), "{out}");
    let opts = LoadOptions::default();
    let a = heightfield::load(&dir.join("cpu.tif"), &opts).unwrap();
    let b = heightfield::load(&dir.join("gpu.tif"), &opts).unwrap();
    let rms = (a
        .data()
        .iter()
        .zip(b.data())
        .map(|(x, y)| f64::from(x - y).powi(2))
        .sum::<f64>()
        / a.data().len() as f64)
        .sqrt();
    assert!(rms / 0.25 <= 0.02, "GPU vs CPU {:.4} d RMS", rms / 0.25);
}

#[test]
fn mesh_to_particles_writes_the_shell_and_prints_mass_and_inertia() {
    let dir = temp_dir("mesh");
    let barrel = assets().join("barrel.obj");
    let barrel = barrel.to_str().unwrap();
    let out = ok(&run(
        &[
            "convert",
            "mesh-to-particles",
            barrel,
            "--particle-scale",
            "0.1",
            "--out",
            "barrel.ply",
        ],
        &dir,
    ));
    assert!(out.contains("particles") && out.contains("mass") && out.contains("inertia"));
    let set = read_particles(&dir.join("barrel.ply")).unwrap();
    assert!(set.len() > 100, "{}", set.len());
    assert!(set.body.iter().all(|&b| b == 0) && set.frozen.iter().all(|&f| !f));
    let json = ok(&run(
        &[
            "convert",
            "mesh-to-particles",
            barrel,
            "--figure1-density",
            "0.5",
            "--density",
            "1000",
            "--out",
            "barrel.npy",
            "--json",
        ],
        &dir,
    ));
    let v: serde_json::Value = serde_json::from_str(&json).unwrap();
    let n = v["particles"].as_u64().unwrap() as usize;
    assert_eq!(read_particles(&dir.join("barrel.npy")).unwrap().len(), n);
    let (m, vol) = (
        v["mass_kg"].as_f64().unwrap(),
        v["volume_m3"].as_f64().unwrap(),
    );
    assert!((m - 1000.0 * vol).abs() < 1e-3 * m, "mass {m} volume {vol}");
    let i = &v["inertia_kg_m2"];
    assert!((0..3).all(|k| i[k][k].as_f64().unwrap() > 0.0), "{i}");
}

#[test]
fn bad_inputs_are_one_line_naming_the_file() {
    let dir = temp_dir("bad");
    write_terrain(&dir);
    let h2p = |extra: &[&str]| run(&args(&["convert", "heightmap-to-particles"], extra), &dir);
    let line = one_line_error(&h2p(&["missing.png", "--out", "a.ply"]));
    assert!(line.contains("missing.png"), "{line}");
    let line = one_line_error(&h2p(&[
        "terrain.npy",
        "--out",
        "a.ply",
        "--region",
        "5,5,15,15",
    ]));
    assert!(
        line.contains("terrain.npy") && line.contains("outside"),
        "{line}"
    );
    let line = one_line_error(&h2p(&[
        "terrain.npy",
        "--out",
        "a.ply",
        "--region",
        "1,1,7,5",
    ]));
    assert!(
        line.contains("--region") && line.contains("square"),
        "{line}"
    );
    let line = one_line_error(&h2p(&["terrain.npy", "--out", "a.txt"]));
    assert!(line.contains("a.txt") && line.contains(".ply"), "{line}");
    let line = one_line_error(&h2p(&[
        "terrain.npy",
        "--out",
        "a.ply",
        "--particle-scale",
        "0",
    ]));
    assert!(line.contains("--particle-scale"), "{line}");
    std::fs::write(dir.join("nan.ply"), "ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\nproperty float y\nproperty float z\nend_header\n1 nan 2\n").unwrap();
    std::fs::write(dir.join("short.ply"), "ply\nformat binary_little_endian 1.0\nelement vertex 1000\nproperty float x\nproperty float y\nproperty float z\nend_header\n").unwrap();
    for (file, what) in [
        ("nan.ply", "non-finite"),
        ("short.ply", "truncated"),
        ("terrain.npy", "shape"),
    ] {
        let line = one_line_error(&run(
            &args(
                &[
                    "convert",
                    "particles-to-heightmap",
                    file,
                    "--heightmap",
                    "terrain.npy",
                    "--out",
                    "h.npy",
                ],
                &PATCH,
            ),
            &dir,
        ));
        assert!(line.contains(file) && line.contains(what), "{line}");
    }
    ok(&run(
        &args(
            &[
                "convert",
                "heightmap-to-particles",
                "terrain.npy",
                "--out",
                "p.ply",
            ],
            &PATCH,
        ),
        &dir,
    ));
    let line = one_line_error(&run(
        &args(
            &[
                "convert",
                "particles-to-heightmap",
                "p.ply",
                "--heightmap",
                "terrain.npy",
                "--out",
                "h.npy",
                "--resolution",
                "0",
            ],
            &PATCH,
        ),
        &dir,
    ));
    assert!(line.contains("--resolution"), "{line}");
    std::fs::write(dir.join("empty.obj"), "# nothing\n").unwrap();
    std::fs::write(
        dir.join("nan.obj"),
        "v 0 0 0\nv 1 0 0\nv 0 nan 0\nf 1 2 3\n",
    )
    .unwrap();
    for mesh in ["empty.obj", "nan.obj", "missing.obj", "terrain.npy"] {
        let line = one_line_error(&run(
            &[
                "convert",
                "mesh-to-particles",
                mesh,
                "--particle-scale",
                "0.1",
                "--out",
                "m.ply",
            ],
            &dir,
        ));
        assert!(line.contains(mesh), "{line}");
    }
    // Absurdly fine for the mesh: refused before any work.
    let barrel = assets().join("barrel.obj");
    let line = one_line_error(&run(
        &[
            "convert",
            "mesh-to-particles",
            barrel.to_str().unwrap(),
            "--particle-scale",
            "1e-5",
            "--out",
            "m.ply",
        ],
        &dir,
    ));
    assert!(line.contains("barrel.obj"), "{line}");
}

#[test]
fn inputs_are_never_written_over_and_outputs_only_with_force() {
    let dir = temp_dir("overwrite");
    let (terrain, _) = write_terrain(&dir);
    let before = std::fs::read(&terrain).unwrap();
    // --out naming the input, also by another spelling of the path, even with --force.
    for out in ["terrain.npy", "./terrain.npy"] {
        let line = one_line_error(&run(
            &args(
                &[
                    "convert",
                    "heightmap-to-particles",
                    "terrain.npy",
                    "--out",
                    out,
                    "--force",
                ],
                &PATCH,
            ),
            &dir,
        ));
        assert!(line.contains("input"), "{line}");
    }
    ok(&run(
        &args(
            &[
                "convert",
                "heightmap-to-particles",
                "terrain.npy",
                "--out",
                "p.ply",
            ],
            &PATCH,
        ),
        &dir,
    ));
    for out in ["p.ply", "terrain.npy"] {
        let line = one_line_error(&run(
            &args(
                &[
                    "convert",
                    "particles-to-heightmap",
                    "p.ply",
                    "--heightmap",
                    "terrain.npy",
                    "--out",
                    out,
                    "--force",
                ],
                &PATCH,
            ),
            &dir,
        ));
        assert!(line.contains("input") && line.contains(out), "{line}");
    }
    assert_eq!(
        std::fs::read(&terrain).unwrap(),
        before,
        "the input changed"
    );
    // An existing output: refused without --force, untouched; replaced with it.
    std::fs::write(dir.join("taken.npy"), b"keep me").unwrap();
    let p2h = |force: bool| {
        let mut a = vec![
            "convert",
            "particles-to-heightmap",
            "p.ply",
            "--heightmap",
            "terrain.npy",
            "--out",
            "taken.npy",
        ];
        if force {
            a.push("--force");
        }
        run(&a, &dir)
    };
    let line = one_line_error(&p2h(false));
    assert!(
        line.contains("taken.npy") && line.contains("--force"),
        "{line}"
    );
    assert_eq!(std::fs::read(dir.join("taken.npy")).unwrap(), b"keep me");
    ok(&p2h(true));
    let hf = heightfield::load(&dir.join("taken.npy"), &LoadOptions::default()).unwrap();
    assert_eq!((hf.width(), hf.depth()), (12, 12));
}

#[test]
fn bench_convert_json_has_the_fields() {
    let dir = temp_dir("bench");
    let bunny = assets().join("bunny.obj");
    let out = ok(&run(
        &[
            "bench",
            "convert",
            "--json",
            "--runs",
            "1",
            "--resolution",
            "128",
            "--mesh",
            bunny.to_str().unwrap(),
        ],
        &dir,
    ));
    let v: serde_json::Value = serde_json::from_str(&out).unwrap();
    let g = &v["to_granules"];
    assert!(g["granules"].as_u64().unwrap() >= 100_000, "{g}");
    assert!(g["timing"]["median_s"].as_f64().unwrap() > 0.0);
    let h = &v["to_heightfield_cpu"];
    assert_eq!(h["resolution"], 128);
    assert!(h["total"]["median_s"].as_f64().unwrap() > 0.0);
    let shells = v["shells"].as_array().unwrap();
    assert_eq!(shells.len(), 2);
    assert_eq!(shells[0]["density"], 0.25);
    assert_eq!(shells[1]["density"], 0.5);
    let (fine, coarse) = (
        shells[0]["particles"].as_u64().unwrap(),
        shells[1]["particles"].as_u64().unwrap(),
    );
    assert!(fine > 2 * coarse && coarse > 100, "{fine} vs {coarse}");
    match v["to_heightfield_gpu"].as_object() {
        Some(gp) => {
            assert!(!gp["adapter"].as_str().unwrap().is_empty());
            assert!(gp["total"]["median_s"].as_f64().unwrap() > 0.0);
            assert!(gp["rms_vs_cpu_d"].as_f64().unwrap() <= 0.02, "{gp:?}");
        }
        None => assert!(v["gpu_note"].as_str().unwrap().contains("skipped")),
    }
}
