//! The laboratory experiments of `granular::experiment` (docs/dem-repose.md): a pour on a
//! rough frozen base, the axisymmetric collapse out of a lifted cylinder and the quasi-2D
//! collapse behind a lifted gate, run small.
//!
//! `GRANTERRA_EXPERIMENT_RUNS="kind=pour,granules=2000,seed=1;kind=cylinder,column=10,fill=10;..."`
//! runs the `calibrate` test over set-ups and prints one line each (JSON with
//! `GRANTERRA_EXPERIMENT_JSON=dir`); `model=pbd` runs the position-based model.

use granterra_core::granular::MaterialSpec;
use granterra_core::granular::experiment::{
    Base, CollapseSpec, ExperimentReport, ExperimentSpec, PourSpec, run,
};

fn report(spec: &ExperimentSpec, seed: u64) -> ExperimentReport {
    report_with(spec, &MaterialSpec::default(), seed)
}

fn report_with(spec: &ExperimentSpec, material: &MaterialSpec, seed: u64) -> ExperimentReport {
    run(spec, material, seed, &mut |_| true)
        .expect("the experiment runs")
        .report
}

/// One line of a run's measurements.
fn line(r: &ExperimentReport) -> String {
    let d = &r.deposit;
    let col = r.column.map_or(String::new(), |c| {
        format!(
            "H {:.3} m R {:.3} m a {:.2} phi {:.3}, ",
            c.height_m, c.size_m, c.aspect_ratio, c.solid_fraction
        )
    });
    format!(
        "{} seed {}: {} granules, {col}runout {:.3} m (p95 {:.3}), final height {:.3} m, flank {:?} deg ({} bins), normalised runout {:?} (fit {:?}), height {:?} (fit {:?}), rest {} after {:.2} s, {} frames, {} overflows",
        r.kind,
        r.seed,
        r.granules,
        d.runout_m,
        d.runout_p95_m,
        d.final_height_m,
        d.flank_angle_deg,
        d.flank_bins,
        d.normalised_runout,
        d.fit_runout,
        d.normalised_height,
        d.fit_height,
        r.at_rest,
        r.flow_s,
        r.frames,
        r.history_overflow
    )
}

/// The axisymmetric collapse in the suite, small (about 210 granules in a cylinder of radius
/// 6 diameters, lifted at 2 m/s): the container holds its column until it is lifted, the
/// column spreads past it into a deposit lower than itself that comes to rest, every granule
/// is kept, no contact loses its history, and the energy the fall releases is dissipated.
#[test]
fn a_lifted_cylinder_releases_its_column_into_a_deposit() {
    let spec = CollapseSpec {
        column_d: 6.0,
        fill_height_d: 6.0,
        lift_speed_m_s: Some(2.0),
        max_flow_s: 6.0,
        ..CollapseSpec::default()
    };
    let r = report(&ExperimentSpec::CylinderCollapse(spec), 1);
    println!("{}", line(&r));
    assert_eq!(r.history_overflow, 0, "contacts lost their history");
    let col = r.column.expect("a collapse reports its column");
    let d = r.particle_scale_m;
    assert_eq!(col.granules, r.granules, "granules kept");
    assert!((col.size_m - 6.0 * d).abs() < 1e-6);
    assert!(
        col.height_m > 4.0 * d && col.height_m < 12.0 * d,
        "settled height {} m",
        col.height_m
    );
    // Held: before the lift no particle top lies outside the cylinder's rings.
    let outside = r.column_profile.iter().filter(|p| p[0] > col.size_m + d);
    assert!(
        outside.clone().all(|p| p[1] == 0.0),
        "sand outside the cylinder"
    );
    let dep = r.deposit;
    assert!(r.at_rest, "the deposit comes to rest in 6 s");
    assert!(
        dep.runout_m > col.size_m + 2.0 * d,
        "runout {} m, cylinder {} m",
        dep.runout_m,
        col.size_m
    );
    assert!(dep.final_height_m < col.height_m + d);
    assert!(dep.flank_angle_deg.is_some(), "the deposit has a flank");
    let (e0, e1) = (r.energy[0], *r.energy.last().unwrap());
    let released = e0.potential - e1.potential;
    assert!(released > 0.0, "the collapse lowers the sand");
    assert!(
        e1.kinetic < 0.01 * released,
        "kinetic {} of {released} released",
        e1.kinetic
    );
}

/// Calibration runs: `GRANTERRA_EXPERIMENT_RUNS` (see the module docs; keys `kind` = `pour`,
/// `cylinder` or `channel`, `seed`, `granules`, `column`, `fill`, `width`, `lift` (m/s),
/// `wall` (friction), `rough` (0 or 1), `scale` (m), and the material's `preset` (`sand`,
/// `gravel`, `rubble`), `friction`, `rolling`, `damping`, `model` (`dem`, `pbd`),
/// `iterations`, `substeps` (the fewest a frame), `relaxation`, `mass_scaling`, `restitution`).
#[test]
#[ignore = "calibration; run explicitly"]
fn calibrate() {
    let list = std::env::var("GRANTERRA_EXPERIMENT_RUNS").unwrap_or_default();
    for item in list.split(';').filter(|s| !s.is_empty()) {
        let (mut kind, mut seed) = ("pour".to_owned(), 1u64);
        let mut pour = PourSpec::default();
        let mut col = CollapseSpec::default();
        let mut material = String::new();
        for kv in item.split(',') {
            let (k, v) = kv.split_once('=').expect("key=value");
            match k {
                "kind" => kind = v.to_owned(),
                "seed" => seed = v.parse().unwrap(),
                "granules" => pour.granules = v.parse().unwrap(),
                "column" => col.column_d = v.parse().unwrap(),
                "fill" => col.fill_height_d = v.parse().unwrap(),
                "width" => col.channel_width_d = Some(v.parse().unwrap()),
                "lift" => col.lift_speed_m_s = Some(v.parse().unwrap()),
                "wall" => col.wall_friction = Some(v.parse().unwrap()),
                "rough" => {
                    let b = if v == "1" { Base::Rough } else { Base::Flat };
                    pour.base = b;
                    col.base = b;
                }
                "scale" => {
                    pour.particle_scale_m = v.parse().unwrap();
                    col.particle_scale_m = pour.particle_scale_m;
                }
                // Material keys, read as the scene's [material] table reads them.
                "preset" | "model" => material += &format!("{k} = \"{v}\"\n"),
                "iterations" | "substeps" => {
                    let name = if k == "substeps" { "min_substeps" } else { k };
                    let n: u32 = v.parse().unwrap();
                    material += &format!("{name} = {n}\n");
                }
                "friction" | "rolling" | "damping" | "relaxation" | "mass_scaling"
                | "restitution" => {
                    let name = if k == "rolling" {
                        "rolling_friction"
                    } else {
                        k
                    };
                    let x: f32 = v.parse().unwrap();
                    material += &format!("{name} = {x:?}\n");
                }
                _ => panic!("unknown key {k}"),
            }
        }
        let m: MaterialSpec = toml::from_str(&material).expect("material keys");
        let spec = match kind.as_str() {
            "pour" => ExperimentSpec::Pour(pour),
            "cylinder" => ExperimentSpec::CylinderCollapse(col),
            "channel" => ExperimentSpec::ChannelCollapse(col),
            _ => panic!("unknown kind {kind}"),
        };
        let t = std::time::Instant::now();
        let r = report_with(&spec, &m, seed);
        if let Ok(dir) = std::env::var("GRANTERRA_EXPERIMENT_JSON") {
            let name = item.replace([',', '='], "_");
            let text = serde_json::to_string(&r).unwrap();
            std::fs::write(format!("{dir}/{name}.json"), text).unwrap();
        }
        println!(
            "EXP {item}: {} ({:.0} s)",
            line(&r),
            t.elapsed().as_secs_f32()
        );
    }
}

/// The axisymmetric columns of the laboratory table: (radius, fill height) in diameters for
/// settled aspect ratios near 0.5, 1, 2 and 5 (the rain packs looser than the fill's granule
/// count assumes, so the settled columns stand about 1.3 times the fill).
const CYLINDERS: [(f32, f32); 4] = [(16.0, 6.0), (12.0, 9.0), (10.0, 15.0), (8.0, 30.0)];
/// The channel columns of the table: (length, fill height) in diameters, 8 diameters wide.
const CHANNELS: [(f32, f32); 4] = [(24.0, 9.0), (16.0, 12.0), (12.0, 18.0), (8.0, 30.0)];
/// The laboratory bound on a collapse: normalised runout and final height within 25 % of the
/// published fits.
const FIT_TOLERANCE: f32 = 0.25;

/// The standard pour over five seeds, mean and spread (the docs' laboratory table).
fn pour_angles(granules: usize) -> Vec<f32> {
    (1..=5)
        .map(|seed| {
            let spec = ExperimentSpec::Pour(PourSpec {
                granules,
                ..PourSpec::default()
            });
            let r = report(&spec, seed);
            assert_eq!(
                r.history_overflow, 0,
                "seed {seed}: contacts lost their history"
            );
            assert!(r.at_rest, "seed {seed}: the pile comes to rest");
            r.deposit
                .flank_angle_deg
                .expect("a poured cone has a flank")
        })
        .collect()
}

/// The laboratory collapse of `kind` (`cylinder` or `channel`) of a column `column_d`
/// diameters in radius (or length) filled `fill_height_d` high, lifted at once.
fn collapse(kind: &str, column_d: f32, fill_height_d: f32) -> ExperimentSpec {
    let c = CollapseSpec {
        column_d,
        fill_height_d,
        ..CollapseSpec::default()
    };
    if kind == "cylinder" {
        ExperimentSpec::CylinderCollapse(c)
    } else {
        ExperimentSpec::ChannelCollapse(c)
    }
}

/// Checks each collapse against its published fit; returns the misses, one line each.
fn fit_misses(kind: &str, runs: &[(f32, f32)]) -> Vec<String> {
    let mut misses = Vec::new();
    for &(column_d, fill_height_d) in runs {
        let r = report(&collapse(kind, column_d, fill_height_d), 1);
        println!("{}", line(&r));
        assert_eq!(r.history_overflow, 0);
        let d = r.deposit;
        let a = r.column.unwrap().aspect_ratio;
        for (what, got, fit) in [
            ("runout", d.normalised_runout, d.fit_runout),
            ("final height", d.normalised_height, d.fit_height),
        ] {
            let (got, fit) = (got.unwrap(), fit.unwrap());
            if (got / fit - 1.0).abs() > FIT_TOLERANCE {
                misses.push(format!("{kind} a = {a:.2}: {what} {got:.2}, fit {fit:.2}"));
            }
        }
    }
    misses
}

/// The target for a poured pile: 800 and 2,000 granules poured onto the rough base stand at
/// 30-35 degrees by the ring profile, as the mean over five seeds. Not met: the sand preset
/// stands steeper (figures in docs/dem-lab.md). Ten pours take about 50 minutes of one core.
#[test]
#[ignore = "target not met: the sand preset pours steeper than 35 degrees (docs/dem-lab.md)"]
fn poured_sand_stands_at_thirty_to_thirty_five_degrees() {
    for n in [800, 2000] {
        let a = pour_angles(n);
        let mean = a.iter().sum::<f32>() / a.len() as f32;
        println!("{n} granules: {a:?}, mean {mean:.1} degrees");
        assert!((30.0..=35.0).contains(&mean), "{n} granules: {mean}");
    }
}

/// Axisymmetric collapses at a = 0.5, 1, 2 and 5 against Lube et al. 2004: normalised
/// runout and final height within 25 % of the fits.
#[test]
#[ignore = "target not met at a = 5 (docs/dem-lab.md); about 15 minutes of one core"]
fn cylinder_collapses_follow_lube_2004() {
    let misses = fit_misses("cylinder", &CYLINDERS);
    assert!(misses.is_empty(), "{misses:#?}");
}

/// Quasi-2D collapses at a = 0.5, 1, 2 and 5 against Lajeunesse et al. 2005.
#[test]
#[ignore = "target not met: channel runout at a = 0.5 is 40 % short, final height at a = 5 is 34 % tall (docs/dem-lab.md)"]
fn channel_collapses_follow_lajeunesse_2005() {
    let misses = fit_misses("channel", &CHANNELS);
    assert!(misses.is_empty(), "{misses:#?}");
}

/// The collapses' flanks within 8 degrees of the 800-granule pour's mean angle.
#[test]
#[ignore = "target not met: collapse flanks 23-37 degrees against a pour of about 40 (docs/dem-lab.md)"]
fn collapse_flanks_stand_within_eight_degrees_of_the_pour() {
    let pours = pour_angles(800);
    let pour = pours.iter().sum::<f32>() / pours.len() as f32;
    let mut misses = Vec::new();
    for (kind, runs) in [("cylinder", &CYLINDERS), ("channel", &CHANNELS)] {
        for &(column_d, fill_height_d) in runs {
            let r = report(&collapse(kind, column_d, fill_height_d), 1);
            let flank = r.deposit.flank_angle_deg.unwrap_or(0.0);
            if (flank - pour).abs() > 8.0 {
                misses.push(format!(
                    "{kind} {column_d} x {fill_height_d}: flank {flank:.1}"
                ));
            }
        }
    }
    assert!(misses.is_empty(), "pour {pour:.1} degrees: {misses:#?}");
}
