//! Would another granular material keep the heightfield <-> granules conversions? A
//! measurement tool (every test is ignored; run with `--ignored --nocapture`): the converted
//! patch's material is replaced by one given as
//! `GRANTERRA_TRIAL_MATERIAL="friction=0.25,rolling=0.1"` (the sand preset with those keys
//! overridden; the keys of tests/granular_settle.rs's `GRANTERRA_SETTLE_MATERIAL`: `friction`,
//! `rolling`, `kroll`, `damping`, `stiffness`, `shear_stiffness`, `shear_viscosity`, and
//! `bedrock_friction`, `bedrock_rolling` for the bedrock contact's own coefficients; unset or
//! empty: the preset).
//!
//! - `measure_trial_packing`: the flat packing calibration of tests/convert_calibrate.rs
//!   (`measure_packing`: flat patches 4 and 8 diameters deep, the rendered surface above the
//!   bedrock against the granules per unit area; slope = settled volume per granule,
//!   intercept = surface offset) with the trial material, without and with the settling drag.
//! - `trial_round_trips`: that calibration (or the constants given as
//!   `GRANTERRA_TRIAL_CONSTANTS="v,offset[,slope];v,offset[,slope]"`, undamped then damped
//!   (the slope offset defaults to the preset's), or `preset`: the
//!   committed constants without the drag (3.30 / 0.36 / 0.34) and `Calibration::damped()`), then the round trips of
//!   tests/convert_roundtrip.rs (flat, 20 and 30 degrees, rough; 40 d patch, 4 d deep, 100
//!   frames, the default change smoothing) with those constants, without and with
//!   `Calibration::damped`'s settling drag. Prints RMS, mean and volume as convert_roundtrip
//!   does, and how far the bed moved: the downhill displacement of the live granules'
//!   centroid (downhill: the bedrock's local gradient under each granule's start), the share of
//!   live granules that went more than one diameter downhill, and the creep over the last 20
//!   frames; `GRANTERRA_TRIAL_EXTRA_FRAMES=n` steps n frames more after the round trip's
//!   read-back and prints the further creep (is the bed still going?).
//!
//! Other knobs: `GRANTERRA_TERRAINS` (default `flat,20,30,rough`), `GRANTERRA_TRIAL_DAMPED`
//! (`0`, `1` or `both`, default `both`), `GRANTERRA_SEED` (default 0),
//! `GRANTERRA_TRIAL_CHECKPOINTS` (packing frames, default `100`).
//!
//! The slope offset (`Calibration::slope_offset`) is not re-measured by the flat calibration:
//! the round trips keep the preset's (0.34, damped 0.32) and print the slope offset that would
//! have zeroed each slope's mean error (`slope offset for mean 0`).
//!
//! Measured (commit e8cb7dd's tree: ring top 0.5 d below the surface, change smoothing;
//! RMS d / volume %, seeds 0, 1, 2 unless one is given):
//!
//! - The tool holds the preset with the committed constants to convert_roundtrip bit for bit:
//!   no drag flat 0.040 / -0.38, 20 degrees 0.082 / +0.66, 30 degrees 0.116 / +1.22 (seeds
//!   1, 2: 0.112, 0.110), rough 0.093 / +0.71; damped flat 0.045 / -0.97, 20 0.045 / +0.13,
//!   30 0.071 / -0.00 (0.060, 0.067), rough 0.065 / +0.07. Its 30-degree bed, seed 0: no drag
//!   centroid 0.60 d downhill, 17.5% of live granules more than 1 d, 0.014 d in the last 20 of
//!   the 100 frames, 0.13 d in 200 frames more; damped 0.28 d, 5.1%, 0.004 d, 0.005 d.
//! - The flat packing method today gives the preset 3.207 d^3 / 0.483 d without the drag and
//!   3.202 / 0.521 with it (the committed 3.30 / 0.36 and 3.17 / 0.55 were measured before
//!   the ring changes; the 4 d bed of the method comes back within 0.01 d with them, the 8 d
//!   bed 0.11 d low).
//! - Friction 0.25, rolling 0.1 packs denser: with the preset's constants its 4 d bed comes
//!   back 0.17 d low (damped 0.19). Measured constants 3.093 / 0.425 (damped 3.105 / 0.451).
//!   With them and the preset's slope offsets: no drag flat 0.052, 0.058, 0.044 / -1.51,
//!   -1.70, -1.31 (outside 1%), 20 0.084-0.090, 30 0.242, 0.229, 0.250, rough 0.066-0.085 /
//!   -0.63..-1.01; damped flat 0.033-0.048 / -0.81..-1.29, 20 0.065-0.071 / -0.65..-1.13,
//!   30 0.101, 0.095, 0.089, rough 0.070-0.077 / -0.79..-1.00. Surface offsets taken down by
//!   the flat means and slope offsets raised to zero the slopes' (0.381 / 0.43, damped 0.414 /
//!   0.39): no drag flat 0.031, 0.031, 0.029 / -0.60, -0.65, -0.47, 20 0.089, 0.089, 0.073,
//!   30 0.222, 0.247, 0.225 / -0.36..-0.44, rough 0.075, 0.062, 0.068; damped flat 0.033,
//!   0.043, 0.032 / -0.82, -0.98, -0.80, 20 0.059, 0.070, 0.077 / -0.66, -0.97, -1.39, 30
//!   0.093, 0.083, 0.090 / -0.55, -0.62, -0.74, rough 0.062, 0.069, 0.065.
//! - Its 30-degree bed: no drag the centroid goes 1.60-1.76 d downhill, 55-66% of the live
//!   granules more than 1 d, 0.11-0.18 d in the last 20 frames and 0.45 d in 200 frames more
//!   (a granule 154 d): it does not hold. Damped 0.60-0.66 d, 16-24%, 0.026-0.057 d in the last
//!   20 frames, 0.031 d in 500 frames more (seed 0; the preset 0.005 d): it slows nearly to
//!   a stop, with twice the preset's displacement and an RMS at the 0.1 d bound.

mod convert_support;

use convert_support::*;
use glam::{Quat, Vec3};
use granterra_core::convert::calibration::Calibration;
use granterra_core::convert::{PatchSpec, ToGranulesOptions, to_granules};
use granterra_core::granular::{GranularSim, Material, MaterialSpec};
use granterra_core::heightfield::Heightfield;

/// The material given as `key=value,...` over the sand preset; the error names the variable
/// and the key.
fn parse_material(var: &str, list: &str) -> Result<MaterialSpec, String> {
    let mut m = MaterialSpec::default();
    for kv in list.split(',').map(str::trim).filter(|s| !s.is_empty()) {
        let (k, v) = kv
            .split_once('=')
            .ok_or_else(|| format!("{var}: {kv:?} is not key=value"))?;
        let x: f32 = v
            .trim()
            .parse()
            .map_err(|_| format!("{var}: {k}={v}: not a number"))?;
        let slot = match k.trim() {
            "friction" => &mut m.friction,
            "rolling" => &mut m.rolling_friction,
            "bedrock_friction" => &mut m.bedrock_friction,
            "bedrock_rolling" => &mut m.bedrock_rolling_friction,
            "kroll" => &mut m.rolling_viscosity,
            "damping" => &mut m.damping,
            "stiffness" => &mut m.stiffness,
            "shear_stiffness" => &mut m.shear_stiffness,
            "shear_viscosity" => &mut m.shear_viscosity,
            other => return Err(format!("{var}: unknown key {other:?}")),
        };
        *slot = Some(x);
    }
    Ok(m)
}

/// The trial material and its description.
fn trial_material() -> (Material, String) {
    const VAR: &str = "GRANTERRA_TRIAL_MATERIAL";
    let list = std::env::var(VAR).unwrap_or_default();
    let spec = parse_material(VAR, &list).unwrap_or_else(|e| panic!("{e}"));
    let m = spec
        .resolve()
        .unwrap_or_else(|e| panic!("{VAR}={list:?}: {e}"));
    let name = if list.trim().is_empty() {
        "sand preset".to_string()
    } else {
        format!("sand preset with {list}")
    };
    (m, name)
}

fn env_or(name: &str, default: &str) -> String {
    std::env::var(name).unwrap_or_else(|_| default.to_string())
}

fn env_u64(name: &str, default: u64) -> u64 {
    match std::env::var(name) {
        Ok(v) => v
            .trim()
            .parse()
            .unwrap_or_else(|_| panic!("{name}={v}: not a whole number")),
        Err(_) => default,
    }
}

/// Which settling drags to run: `false` none, `true` `Calibration::damped`'s.
fn damped_modes() -> Vec<bool> {
    match env_or("GRANTERRA_TRIAL_DAMPED", "both").as_str() {
        "0" => vec![false],
        "1" => vec![true],
        "both" => vec![false, true],
        v => panic!("GRANTERRA_TRIAL_DAMPED={v}: expected 0, 1 or both"),
    }
}

/// The comma-separated numbers of `part` of the variable `var` (whose whole value is `g`);
/// a bad one panics naming the variable and the value.
fn numbers(var: &str, g: &str, part: &str) -> Vec<f32> {
    part.split(',')
        .map(|x| {
            x.trim()
                .parse()
                .unwrap_or_else(|_| panic!("{var}={g:?}: {x:?}: not a number"))
        })
        .collect()
}

fn base_calibration(damped: bool) -> Calibration {
    if damped {
        let mut c = Calibration::damped();
        // `GRANTERRA_TRIAL_DRAG="rate,hold,release"`: another settling drag for the damped runs.
        if let Ok(g) = std::env::var("GRANTERRA_TRIAL_DRAG") {
            let f = numbers("GRANTERRA_TRIAL_DRAG", &g, &g);
            assert!(
                f.len() == 3,
                "GRANTERRA_TRIAL_DRAG={g:?}: expected rate,hold,release"
            );
            c.settling = granterra_core::granular::material::SettlingDrag {
                rate: f[0],
                hold_frames: f[1] as u32,
                release_frames: f[2] as u32,
            };
        }
        c
    } else {
        Calibration::undamped()
    }
}

/// The convert_support `convert_and_settle` with the sim's material replaced (the patch's
/// settling drag still comes from its calibration, as `GranulePatch::sim_config` sets it).
/// Also returns the bodies' sim positions before the first frame and at frame
/// `max_frames - 20`.
fn convert_and_settle_with(
    hf: &Heightfield,
    spec: &PatchSpec,
    opts: &ToGranulesOptions,
    material: Material,
    max_frames: u32,
) -> (Settled, Vec<Vec3>, Vec<Vec3>) {
    let patch = to_granules(hf, spec, opts).unwrap();
    let mut sim = GranularSim::new(patch.sim_config(material)).unwrap();
    for chunk in &patch.chunks {
        for r in &chunk.granules {
            sim.add_granule(
                Vec3::from(r.position),
                Quat::from_array(r.orientation),
                Vec3::ZERO,
                r.frozen != 0,
            )
            .unwrap();
        }
    }
    let start = sim.state().bodies.position.clone();
    let mut late = start.clone();
    let mut frames = 0;
    let mut at_rest = false;
    while frames < max_frames {
        if frames + 20 == max_frames {
            late = sim.state().bodies.position.clone();
        }
        let st = sim.step_frame().unwrap();
        frames += 1;
        if st.at_rest {
            at_rest = true;
            break;
        }
    }
    if frames < max_frames && frames + 20 <= max_frames {
        // Came to rest before the late snapshot: nothing moved after it.
        late = sim.state().bodies.position.clone();
    }
    (
        Settled {
            patch,
            sim,
            frames,
            at_rest,
        },
        start,
        late,
    )
}

/// How far the live granules went, diameters (sim units are diameters).
#[derive(Debug, Clone, Copy, Default)]
struct Motion {
    /// Downhill displacement of the live granules' centroid (the mean of each granule's
    /// horizontal displacement along the bedrock's local downhill direction at its start).
    centroid_downhill_d: f64,
    /// Drop of the live granules' centroid.
    centroid_drop_d: f64,
    /// Share of live granules that went more than one diameter downhill.
    share_over_1d: f64,
    /// Largest downhill displacement of a live granule.
    max_downhill_d: f64,
}

/// Unit downhill direction (world x, z) of the bedrock at world (x, z); zero where it is
/// flatter than 0.5 degrees.
fn downhill(hf: &Heightfield, x: f32, z: f32) -> [f64; 2] {
    let g = hf.gradient_at(x, z);
    let (gx, gz) = (f64::from(g[0]), f64::from(g[1]));
    let len = (gx * gx + gz * gz).sqrt();
    if len < 0.5f64.to_radians().tan() {
        [0.0, 0.0]
    } else {
        [-gx / len, -gz / len]
    }
}

fn motion(hf: &Heightfield, st: &Settled, from: &[Vec3], to: &[Vec3]) -> Motion {
    let frozen = &st.sim.state().bodies.frozen;
    let (mut sum_dh, mut sum_dy, mut over, mut max, mut n) = (0.0f64, 0.0f64, 0usize, 0.0f64, 0);
    for b in 0..from.len() {
        if frozen[b] {
            continue;
        }
        let w = st.patch.frame.to_world(from[b]);
        let dir = downhill(hf, w.x, w.z);
        let d = to[b] - from[b];
        let dh = dir[0] * f64::from(d.x) + dir[1] * f64::from(d.z);
        sum_dh += dh;
        sum_dy -= f64::from(d.y);
        over += usize::from(dh > 1.0);
        max = max.max(dh);
        n += 1;
    }
    let n = n.max(1) as f64;
    Motion {
        centroid_downhill_d: sum_dh / n,
        centroid_drop_d: sum_dy / n,
        share_over_1d: over as f64 / n,
        max_downhill_d: max,
    }
}

/// The round trip of convert_support `round_trip_with` with the material replaced, and the
/// bed's motion.
fn trial_round_trip(
    hf0: &Heightfield,
    opts: &ToGranulesOptions,
    material: Material,
    extra_frames: u32,
) -> (RoundTrip, Motion, Motion, Option<Motion>) {
    let spec = test_spec();
    let (mut st, start, late) = convert_and_settle_with(hf0, &spec, opts, material, SETTLE_FRAMES);
    let (rt, _) = measure_round_trip(hf0, &spec, &st);
    let end = st.sim.state().bodies.position.clone();
    let total = motion(hf0, &st, &start, &end);
    let last20 = motion(hf0, &st, &late, &end);
    let further = (extra_frames > 0).then(|| {
        for _ in 0..extra_frames {
            st.sim.wake();
            st.sim.step_frame().unwrap();
        }
        let after = st.sim.state().bodies.position.clone();
        motion(hf0, &st, &end, &after)
    });
    (rt, total, last20, further)
}

/// Volume per granule and surface offset from flat patches 4 and 8 diameters deep settled
/// with `material` under `calibration`, as tests/convert_calibrate.rs `measure_packing`
/// measures them, at each checkpoint frame count.
fn measure_packing_with(
    material: Material,
    calibration: Calibration,
    checkpoints: &[u32],
) -> Vec<(u32, f64, f64)> {
    let s = S;
    let mut points = vec![Vec::new(); checkpoints.len()];
    for depth_d in [4.0f32, 8.0] {
        let hf0 = heightfield(21, 4.0 * s, |_, _| 3.0);
        let spec = PatchSpec {
            center_m: [10.0, 10.0],
            size_m: 40.0 * s,
            particle_scale_m: s,
            depth_m: depth_d * s,
        };
        let opts = ToGranulesOptions {
            calibration,
            ..Default::default()
        };
        let (mut st, _, _) = convert_and_settle_with(&hf0, &spec, &opts, material, 0);
        let a = opts.calibration.column_spacing;
        let n_per_area = granules_per_area(&st, &spec, a);
        let t = std::time::Instant::now();
        for (k, &cp) in checkpoints.iter().enumerate() {
            step_until(&mut st, cp);
            let (rms, mean, _, _) = interior_error(&hf0, &spec, &st);
            let h_rendered = depth_d as f64 + mean / s as f64;
            println!(
                "  packing: depth {depth_d} d frame {cp} ({:.1} s wall) live {} frozen {} at_rest {}: \
                 granules/area {n_per_area:.4}; rendered H {h_rendered:.3} d; inner mean err {:+.3} d, rms {:.3} d",
                t.elapsed().as_secs_f64(),
                st.patch.live,
                st.patch.frozen,
                st.at_rest,
                mean / s as f64,
                rms / s as f64,
            );
            points[k].push((n_per_area, h_rendered));
        }
    }
    checkpoints
        .iter()
        .zip(&points)
        .map(|(&cp, p)| {
            let (x0, y0) = p[0];
            let (x1, y1) = p[1];
            let v = (y1 - y0) / (x1 - x0);
            (cp, v, y0 - v * x0)
        })
        .collect()
}

fn checkpoints() -> Vec<u32> {
    env_or("GRANTERRA_TRIAL_CHECKPOINTS", "100")
        .split(',')
        .map(|v| {
            v.trim()
                .parse()
                .unwrap_or_else(|_| panic!("GRANTERRA_TRIAL_CHECKPOINTS: {v:?}: not a frame count"))
        })
        .collect()
}

/// The packing constants for `damped`: measured at the last checkpoint, taken from
/// `GRANTERRA_TRIAL_CONSTANTS`, or the committed ones (`preset`).
fn constants(material: Material, name: &str, damped: bool) -> Calibration {
    let base = base_calibration(damped);
    let given = std::env::var("GRANTERRA_TRIAL_CONSTANTS").ok();
    if let Some(g) = given.as_deref() {
        if g.trim() == "preset" {
            return base;
        }
        let pairs: Vec<&str> = g.split(';').collect();
        let pick = pairs
            .get(usize::from(damped))
            .or(pairs.first())
            .unwrap_or_else(|| panic!("GRANTERRA_TRIAL_CONSTANTS={g:?}: empty"));
        let f = numbers("GRANTERRA_TRIAL_CONSTANTS", g, pick);
        assert!(
            f.len() == 2 || f.len() == 3,
            "GRANTERRA_TRIAL_CONSTANTS={g:?}: expected volume_per_granule,surface_offset[,slope_offset]"
        );
        return Calibration {
            volume_per_granule: f[0],
            surface_offset: f[1],
            slope_offset: f.get(2).copied().unwrap_or(base.slope_offset),
            ..base
        };
    }
    let measured = measure_packing_with(material, base, &checkpoints());
    for (cp, v, off) in &measured {
        println!(
            "{name}, drag {}: after {cp} frames volume_per_granule = {v:.4} d^3, surface_offset = {off:.4} d",
            if damped { "damped" } else { "off" }
        );
    }
    let &(_, v, off) = measured.last().unwrap();
    Calibration {
        volume_per_granule: v as f32,
        surface_offset: off as f32,
        ..base
    }
}

#[test]
#[ignore = "measurement; prints the packing constants of GRANTERRA_TRIAL_MATERIAL"]
fn measure_trial_packing() {
    let (material, name) = trial_material();
    println!("material: {name}: {material:?}");
    for damped in damped_modes() {
        let measured = measure_packing_with(material, base_calibration(damped), &checkpoints());
        for (cp, v, off) in measured {
            println!(
                "{name}, drag {}: after {cp} frames volume_per_granule = {v:.4} d^3, surface_offset = {off:.4} d",
                if damped { "damped" } else { "off" }
            );
        }
    }
}

#[test]
#[ignore = "measurement; prints round trips with GRANTERRA_TRIAL_MATERIAL and its constants"]
fn trial_round_trips() {
    let (material, name) = trial_material();
    println!("material: {name}: {material:?}");
    let seed = env_u64("GRANTERRA_SEED", 0);
    let extra = env_u64("GRANTERRA_TRIAL_EXTRA_FRAMES", 0) as u32;
    let only = env_or("GRANTERRA_TERRAINS", "flat,20,30,rough");
    let terrains = [
        ("flat", flat_terrain(), 0.0f32),
        ("20", slope_terrain(20.0), 20.0),
        ("30", slope_terrain(30.0), 30.0),
        ("rough", rough_terrain(), 0.0),
    ];
    for damped in damped_modes() {
        let calibration = constants(material, &name, damped);
        println!(
            "{name}, drag {}: volume_per_granule {:.4} d^3, surface_offset {:.4} d, slope_offset {:.2} d",
            if damped { "damped" } else { "off" },
            calibration.volume_per_granule,
            calibration.surface_offset,
            calibration.slope_offset
        );
        for (terrain, hf, deg) in &terrains {
            if !only.split(',').any(|o| o.trim() == *terrain) {
                continue;
            }
            let opts = ToGranulesOptions {
                calibration,
                seed,
                ..Default::default()
            };
            let t = std::time::Instant::now();
            let (rt, total, last20, further) = trial_round_trip(hf, &opts, material, extra);
            let slope_fix = if *deg > 0.0 {
                // The surface stands slope_offset * tan higher per unit of the offset's
                // removed granules: the offset that zeroes the mean.
                format!(
                    "; slope offset for mean 0: {:.2}",
                    f64::from(calibration.slope_offset)
                        + rt.mean_d / f64::from(deg.to_radians().tan())
                )
            } else {
                String::new()
            };
            println!(
                "seed {seed} drag {} {terrain}: rms {:.3} d mean {:+.3} d volume {:+.2}% ({} frames, at rest {}, {} live, {:.1} s){slope_fix}",
                if damped { "damped" } else { "off" },
                rt.rms_d,
                rt.mean_d,
                rt.volume_pct,
                rt.frames,
                rt.frames < SETTLE_FRAMES,
                rt.granules,
                t.elapsed().as_secs_f64()
            );
            println!(
                "  moved: centroid {:+.3} d downhill, dropped {:+.3} d; {:.1}% of live granules > 1 d downhill, largest {:.2} d; last 20 frames: centroid {:+.4} d downhill, {:.1}% > 1 d",
                total.centroid_downhill_d,
                total.centroid_drop_d,
                100.0 * total.share_over_1d,
                total.max_downhill_d,
                last20.centroid_downhill_d,
                100.0 * last20.share_over_1d,
            );
            if let Some(f) = further {
                println!(
                    "  {extra} frames more: centroid {:+.4} d downhill, dropped {:+.4} d, {:.1}% of live granules > 1 d downhill, largest {:.2} d",
                    f.centroid_downhill_d,
                    f.centroid_drop_d,
                    100.0 * f.share_over_1d,
                    f.max_downhill_d
                );
            }
        }
    }
}
