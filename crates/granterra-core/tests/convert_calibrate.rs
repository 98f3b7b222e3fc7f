//! Measures the packing constants of `granterra_core::convert::calibration` (ignored: run with
//! `cargo test -p granterra-core --test convert_calibrate -- --ignored --nocapture`), and
//! tests the edge correction on a small patch.
//!
//! Flat patches of two depths are stacked with the current calibration, settled with the CPU
//! stepper and converted back after 25, 50, 100 and 200 frames; the rendered surface height
//! above the bedrock against the granules per unit area gives the settled volume per granule
//! (slope) and the surface offset (intercept). `measure_edge_band` gives the edge correction
//! (`Calibration::edge_lift`): the error of the live column bands next to the frozen ring
//! over the interior's.

mod convert_support;

use convert_support::*;
use glam::Vec3;
use granterra_core::convert::{PatchSpec, ToGranulesOptions};

/// The material of a measurement: the sand preset in the DEM, or in the position-based model
/// with `GRANTERRA_MODEL=pbd`.
fn measured_material() -> granterra_core::granular::Material {
    use granterra_core::granular::{GranularModel, Material};
    match std::env::var("GRANTERRA_MODEL").as_deref() {
        Ok("pbd") => Material {
            model: GranularModel::Pbd,
            ..Material::default()
        },
        _ => Material::default(),
    }
}

#[test]
#[ignore = "measurement; prints the calibration"]
fn measure_packing() {
    let s = 0.25f32;
    let checkpoints = [25u32, 50, 100, 200];
    let mut points = vec![Vec::new(); checkpoints.len()];
    for depth_d in [4.0f32, 8.0] {
        let hf0 = heightfield(21, 4.0 * s, |_, _| 3.0);
        let spec = PatchSpec {
            center_m: [10.0, 10.0],
            size_m: 40.0 * s,
            particle_scale_m: s,
            depth_m: depth_d * s,
        };
        // `GRANTERRA_UNDAMPED=1` measures `Calibration::undamped` (no settling drag).
        let opts = if std::env::var("GRANTERRA_UNDAMPED").is_ok_and(|v| v == "1") {
            ToGranulesOptions {
                calibration: granterra_core::convert::calibration::Calibration::undamped(),
                ..ToGranulesOptions::default()
            }
        } else {
            ToGranulesOptions::default()
        };
        let mut st = convert_and_settle_in(&hf0, &spec, &opts, 0, measured_material());
        let a = opts.calibration.column_spacing;
        let n_per_area = granules_per_area(&st, &spec, a);
        let t = std::time::Instant::now();
        for (k, &cp) in checkpoints.iter().enumerate() {
            step_until(&mut st, cp);
            let (rms, mean, hf, r) = interior_error(&hf0, &spec, &st);
            let (rms_all, _) = rms_and_mean(&hf0, &hf, r.blended);
            let h_rendered = depth_d as f64 + mean / s as f64;
            println!(
                "depth {depth_d} d frame {cp} ({:.1} s wall) live {} frozen {} at_rest {}: granules/area {n_per_area:.4}; \
                 rendered H {h_rendered:.3} d; inner mean err {:.3} d, rms {:.3} d; rms with border {:.3} d; volume {:+.3}%",
                t.elapsed().as_secs_f64(),
                st.patch.live,
                st.patch.frozen,
                st.at_rest,
                mean / s as f64,
                rms / s as f64,
                rms_all / s as f64,
                100.0 * (r.volume_after_m3 / r.volume_before_m3 - 1.0),
            );
            points[k].push((n_per_area, h_rendered));
        }
    }
    for (k, p) in points.iter().enumerate() {
        let (x0, y0) = p[0];
        let (x1, y1) = p[1];
        let v = (y1 - y0) / (x1 - x0);
        let off = y0 - v * x0;
        println!(
            "after {} frames: volume_per_granule = {v:.4} d^3, surface_offset = {off:.4} d",
            checkpoints[k]
        );
    }
}

/// Round trips of the four test terrains under settling drags given as
/// `GRANTERRA_SETTLING="rate,hold,release;..."` (default: off and the calibrated drag), and
/// frames as `GRANTERRA_SETTLE_FRAMES` (default 100), constants as
/// `GRANTERRA_CONSTANTS="volume,surface,slope"`, the model as `GRANTERRA_MODEL`. Prints RMS,
/// mean and volume.
#[test]
#[ignore = "measurement; prints round trips per settling drag"]
fn measure_settling() {
    use granterra_core::convert::calibration::{Calibration, SETTLING_DRAG};
    use granterra_core::granular::material::SettlingDrag;
    let drags: Vec<SettlingDrag> = match std::env::var("GRANTERRA_SETTLING") {
        Ok(v) => v
            .split(';')
            .map(|d| {
                let f: Vec<f32> = d.split(',').map(|x| x.trim().parse().unwrap()).collect();
                SettlingDrag {
                    rate: f[0],
                    hold_frames: f[1] as u32,
                    release_frames: f[2] as u32,
                }
            })
            .collect(),
        Err(_) => vec![SettlingDrag::OFF, SETTLING_DRAG],
    };
    let frames: u32 = std::env::var("GRANTERRA_SETTLE_FRAMES")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(SETTLE_FRAMES);
    let seed: u64 = std::env::var("GRANTERRA_SEED")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(0);
    let only = std::env::var("GRANTERRA_TERRAINS").unwrap_or("flat,20,30,rough".into());
    let terrains = [
        ("flat", flat_terrain()),
        ("20", slope_terrain(20.0)),
        ("30", slope_terrain(30.0)),
        ("rough", rough_terrain()),
    ];
    // `GRANTERRA_CONSTANTS="volume,surface,slope"` in place of the calibration's constants.
    let base = match std::env::var("GRANTERRA_CONSTANTS") {
        Ok(v) => {
            let c: Vec<f32> = v.split(',').map(|x| x.trim().parse().unwrap()).collect();
            Calibration {
                volume_per_granule: c[0],
                surface_offset: c[1],
                slope_offset: c[2],
                ..Calibration::default()
            }
        }
        Err(_) => Calibration::default(),
    };
    for d in drags {
        for (name, hf) in &terrains {
            if !only.split(',').any(|o| o == *name) {
                continue;
            }
            let opts = ToGranulesOptions {
                calibration: Calibration {
                    settling: d,
                    ..base
                },
                seed,
                ..Default::default()
            };
            let t = std::time::Instant::now();
            let (rt, _, _) = round_trip_in(hf, &test_spec(), &opts, frames, measured_material());
            println!(
                "seed {seed} drag {} x{}+{} {name}: rms {:.3} d mean {:+.3} d (rms about the mean {:.3} d) volume {:+.2}% ({} frames, {:.1} s)",
                d.rate,
                d.hold_frames,
                d.release_frames,
                rt.rms_d,
                rt.mean_d,
                (rt.rms_d * rt.rms_d - rt.mean_d * rt.mean_d)
                    .max(0.0)
                    .sqrt(),
                rt.volume_pct,
                rt.frames,
                t.elapsed().as_secs_f64()
            );
        }
    }
}

/// Round trips of flat patches given as `GRANTERRA_PATCHES="size_m,scale_m,depth_m,cell_m;..."`
/// (default: the world cycle's 5 m patch at 0.25 m, 1 m and 0.75 m deep, on 0.25 m and 0.5 m
/// cells), 100 frames: RMS, mean and volume change (issue 6's depth/cell-size gain).
#[test]
#[ignore = "measurement; prints round trips per patch geometry"]
fn measure_patch_geometry() {
    let list = std::env::var("GRANTERRA_PATCHES")
        .unwrap_or("5,0.25,1,0.25;5,0.25,0.75,0.25;5,0.25,1,0.5;10,0.25,1,1".into());
    for p in list.split(';') {
        let f: Vec<f32> = p.split(',').map(|x| x.trim().parse().unwrap()).collect();
        let (size, scale, depth, cell) = (f[0], f[1], f[2], f[3]);
        let extent = 4.0 * size;
        let n = (extent / cell).round() as usize + 1;
        let hf0 = heightfield(n, cell, |_, _| 3.0);
        let spec = PatchSpec {
            center_m: [0.5 * extent, 0.5 * extent],
            size_m: size,
            particle_scale_m: scale,
            depth_m: depth,
        };
        let opts = ToGranulesOptions::default();
        let t = std::time::Instant::now();
        let (rt, hf, st) = round_trip_with(&hf0, &spec, &opts, SETTLE_FRAMES);
        // Mean error (diameters) by distance from the patch's edge, in samples: negative
        // distances are the border band outside the patch.
        let rect = spec.rect(&hf0).unwrap();
        let mut rings: std::collections::BTreeMap<i64, (f64, usize)> = Default::default();
        for z in rect.z0.saturating_sub(3)..(rect.z1() + 3).min(hf.depth()) {
            for x in rect.x0.saturating_sub(3)..(rect.x1() + 3).min(hf.width()) {
                let (xi, zi) = (x as i64, z as i64);
                let dx = (xi - rect.x0 as i64).min(rect.x1() as i64 - 1 - xi);
                let dz = (zi - rect.z0 as i64).min(rect.z1() as i64 - 1 - zi);
                let d = dx.min(dz);
                let e = rings.entry(d.min(8)).or_default();
                e.0 += f64::from(hf.get(x, z) - hf0.get(x, z)) / f64::from(scale);
                e.1 += 1;
            }
        }
        let profile: Vec<String> = rings
            .iter()
            .map(|(d, (s, n))| format!("{d}:{:+.3}", s / *n as f64))
            .collect();
        println!(
            "  mean error by samples from the edge: {}",
            profile.join(" ")
        );
        println!(
            "patch {size} m at {scale} m, {depth} m deep, {cell} m cells: rms {:.3} d mean {:+.3} d volume {:+.2}% \
             ({} live, {} frozen, columns {:?}, {:.1} s)",
            rt.rms_d,
            rt.mean_d,
            rt.volume_pct,
            st.patch.live,
            st.patch.frozen,
            st.patch.columns,
            t.elapsed().as_secs_f64()
        );
    }
}

/// The samples from the patch's edge whose error the edge test bounds (the band that stood
/// +0.07..+0.27 d high before the ring was placed last and the edge corrected).
const EDGE_SAMPLES: std::ops::RangeInclusive<i64> = 1..=5;

/// A flat round trip of a `size` m patch at `scale` m, `depth` m deep, on `cell` m samples:
/// the volume change (percent), the mean error (diameters) by samples from the patch's edge
/// (negative: the border band outside) and by live column band from the ring (-1: the samples
/// over the ring's part of the patch; 6: the sixth band and farther in).
struct EdgeProfile {
    volume_pct: f64,
    by_sample: std::collections::BTreeMap<i64, (f64, usize)>,
    by_band: std::collections::BTreeMap<i64, (f64, usize)>,
}

impl EdgeProfile {
    fn mean(m: &std::collections::BTreeMap<i64, (f64, usize)>, keep: impl Fn(i64) -> bool) -> f64 {
        let (s, n) = m
            .iter()
            .filter(|(k, _)| keep(**k))
            .fold((0.0, 0usize), |(s, n), (_, (a, b))| (s + a, n + b));
        s / n.max(1) as f64
    }
    fn line(m: &std::collections::BTreeMap<i64, (f64, usize)>) -> String {
        m.iter()
            .map(|(d, (s, n))| format!("{d}:{:+.3}", s / *n as f64))
            .collect::<Vec<_>>()
            .join(" ")
    }
}

fn edge_profile(
    [size, scale, depth, cell]: [f32; 4],
    opts: &ToGranulesOptions,
    seeds: &[u64],
) -> EdgeProfile {
    let extent = 4.0 * size;
    let n = (extent / cell).round() as usize + 1;
    let hf0 = heightfield(n, cell, |_, _| 3.0);
    let spec = PatchSpec {
        center_m: [0.5 * extent, 0.5 * extent],
        size_m: size,
        particle_scale_m: scale,
        depth_m: depth,
    };
    let mut out = EdgeProfile {
        volume_pct: 0.0,
        by_sample: Default::default(),
        by_band: Default::default(),
    };
    let rect = spec.rect(&hf0).unwrap();
    for &seed in seeds {
        let opts = ToGranulesOptions {
            seed,
            ..opts.clone()
        };
        let (rt, hf, st) = round_trip_with(&hf0, &spec, &opts, SETTLE_FRAMES);
        out.volume_pct += rt.volume_pct / seeds.len() as f64;
        let a = opts.calibration.column_spacing;
        let nc = st.patch.columns[0] as i64;
        let size_sim = size / scale;
        let first = 0.5 * (size_sim - (nc - 1) as f32 * a);
        for z in rect.z0.saturating_sub(3)..(rect.z1() + 3).min(hf.depth()) {
            for x in rect.x0.saturating_sub(3)..(rect.x1() + 3).min(hf.width()) {
                let err = f64::from(hf.get(x, z) - hf0.get(x, z)) / f64::from(scale);
                let (xi, zi) = (x as i64, z as i64);
                let dx = (xi - rect.x0 as i64).min(rect.x1() as i64 - 1 - xi);
                let dz = (zi - rect.z0 as i64).min(rect.z1() as i64 - 1 - zi);
                let e = out.by_sample.entry(dx.min(dz).min(10)).or_default();
                e.0 += err;
                e.1 += 1;
                if dx.min(dz) < 0 {
                    continue;
                }
                let w = hf.sample_to_world(x, z);
                let sim = st.patch.frame.to_sim(Vec3::new(w[0], 0.0, w[1]));
                let cx = ((sim.x - first) / a).round() as i64;
                let cz = ((sim.z - first) / a).round() as i64;
                let band = cx.min(cz).min(nc - 1 - cx).min(nc - 1 - cz).clamp(-1, 6);
                let e = out.by_band.entry(band).or_default();
                e.0 += err;
                e.1 += 1;
            }
        }
    }
    out
}

/// The edge correction: flat patches given as `GRANTERRA_PATCHES="size_m,scale_m,depth_m,cell_m;..."`
/// (default: 5 m and 10 m at 0.25 m, 1 m deep, and 5 m 0.75 m deep, on 0.25 m cells),
/// seeds `GRANTERRA_SEEDS` (default 0,1,2), with `GRANTERRA_EDGE_LIFT="b0,b1,b2,b3"` in place
/// of the calibration's (`0,0,0,0` measures from scratch) and `GRANTERRA_DAMPED=1` for
/// `Calibration::damped`. Prints the mean error by samples from the edge and by live column
/// band from the ring, and for each corrected band the lift that would bring it to the
/// interior's mean (bands 4 and farther): the current lift plus the band's excess.
/// Measured (seeds 0-2, 100 frames, lifts 0): 5 m 1 m deep excess by band -0.12 / +0.05 /
/// +0.10 / +0.03 d, 10 m -0.12 / +0.06 / +0.07 / +0.05; `EDGE_LIFT` is their mean for bands
/// 1-3, rounded; band 0 is left (more granules there raised bands 1-2 by up to 0.1 d).
#[test]
#[ignore = "measurement; prints the edge correction"]
fn measure_edge_band() {
    use granterra_core::convert::calibration::Calibration;
    let list = std::env::var("GRANTERRA_PATCHES")
        .unwrap_or("5,0.25,1,0.25;10,0.25,1,0.25;5,0.25,0.75,0.25".into());
    let seeds: Vec<u64> = std::env::var("GRANTERRA_SEEDS")
        .unwrap_or("0,1,2".into())
        .split(',')
        .map(|v| v.trim().parse().unwrap())
        .collect();
    let mut opts = ToGranulesOptions::default();
    if std::env::var("GRANTERRA_DAMPED").is_ok_and(|v| v == "1") {
        opts.calibration = Calibration::damped();
    }
    if let Ok(v) = std::env::var("GRANTERRA_EDGE_LIFT") {
        for (k, x) in v.split(',').enumerate() {
            opts.calibration.edge_lift[k] = x.trim().parse().unwrap();
        }
    }
    for p in list.split(';') {
        let f: Vec<f32> = p.split(',').map(|x| x.trim().parse().unwrap()).collect();
        let t = std::time::Instant::now();
        let prof = edge_profile([f[0], f[1], f[2], f[3]], &opts, &seeds);
        let interior = EdgeProfile::mean(&prof.by_band, |b| b >= 4);
        let suggested: Vec<String> = opts
            .calibration
            .edge_lift
            .iter()
            .enumerate()
            .map(|(k, l)| {
                let band = EdgeProfile::mean(&prof.by_band, |b| b == k as i64);
                format!("{:.3}", l + (band - interior) as f32)
            })
            .collect();
        println!(
            "patch {p} (size, scale, depth, cell), seeds {seeds:?}, edge_lift {:?}: volume {:+.2}%, \
             samples 1-5 from the edge {:+.3} d, interior {:+.3} d ({:.1} s)",
            opts.calibration.edge_lift,
            prof.volume_pct,
            EdgeProfile::mean(&prof.by_sample, |d| EDGE_SAMPLES.contains(&d)),
            interior,
            t.elapsed().as_secs_f64()
        );
        println!(
            "  mean error by samples from the edge: {}",
            EdgeProfile::line(&prof.by_sample)
        );
        println!(
            "  mean error by column band from the ring: {}",
            EdgeProfile::line(&prof.by_band)
        );
        println!(
            "  edge_lift that levels bands 0-3 with the interior: [{}]",
            suggested.join(", ")
        );
    }
}

/// A 5 m patch at 0.25 m, 1 m deep (20 x 20 diameters, 4 deep) on 0.25 m cells: the sand
/// within 5 samples of the patch's edge and the patch's volume come back. Before the ring was
/// placed after the live granules (it lifted the columns next to it, which then hung on it)
/// and the edge correction, the band stood +0.15 d high and the volume +3.1% / +4.1% (seeds
/// 0 / 1); now (100 frames) see the printed values.
#[test]
fn a_small_patch_keeps_its_edge_and_volume() {
    let seeds = [0, 1, 2];
    let prof = edge_profile(
        [5.0, 0.25, 1.0, 0.25],
        &ToGranulesOptions::default(),
        &seeds,
    );
    let band = EdgeProfile::mean(&prof.by_sample, |d| EDGE_SAMPLES.contains(&d));
    println!(
        "volume {:+.2}%, samples 1-5 from the edge {band:+.3} d; by sample {}",
        prof.volume_pct,
        EdgeProfile::line(&prof.by_sample)
    );
    assert!(
        prof.volume_pct.abs() <= 1.0,
        "volume change {:+.2}% over seeds {seeds:?}",
        prof.volume_pct
    );
    assert!(
        band.abs() <= 0.05,
        "samples 1-5 from the edge stand {band:+.3} diameters off: {}",
        EdgeProfile::line(&prof.by_sample)
    );
}
