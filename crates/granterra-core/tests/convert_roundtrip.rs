//! An untouched patch converted to granules, settled with the CPU stepper and converted back
//! keeps its heights and its sand volume.
//!
//! The targets are an RMS height error of at most 0.1 particle diameters and a volume change
//! of at most 1%, on flat, sloped (up to 30 degrees) and rough terrain. Measured with 100
//! settling frames (a 40 x 40 diameter patch, 4 diameters deep, 1 m cells, 0.25 m particles),
//! the frozen ring placed last with its top 0.5 d below the surface and the edge lift
//! (`Calibration::edge_lift`). With the default calibration (the settling drag, 0.5 / t0 for
//! 40 frames released over 20, and the constants measured with it): flat 0.045 d / -0.97%,
//! 20 degrees 0.045 d / +0.13%, 30 degrees 0.071 d / -0.00%, rough 0.065 d / +0.07%: all four
//! inside the targets, all four tested. Without the drag (`Calibration::undamped`): flat
//! 0.040 d / -0.38%, 20 degrees 0.082 d / +0.66%, rough 0.093 d / +0.71% (tested), 30 degrees
//! 0.116 d / +1.22% (an ignored known failure). Rough terrain passes
//! because the splice smooths the change the granules made, not the heights
//! (`Smoothing::Change`): the paper's two 3x3 Gaussians of the heights alone, applied to the
//! terrain itself, give 0.080 d, and the round trip with them gave 0.152 d (0.135 d with the
//! drag; hills low, hollows high). The damped flat volume sits near -1% (the granule count
//! per column moves with the constants in steps that shift a run's mean by +-0.03 d,
//! tests/convert_calibrate.rs `measure_settling`), so its margin is thin. See
//! `granterra_core::convert::calibration`.
//!
//! Without the drag (the constants 3.30 d^3 / 0.36 d / 0.34) the diagnosis is: not a bias but
//! sand moving downhill while the bed settled (at 30 degrees the uphill edge 0.15-0.25 d low
//! and the interior 0.1-0.2 d high; rough: hills low, hollows high), after the placed bed
//! dropped 1.0 d of its 4 d (lattice rounding and the top granule's clearance) and hit its
//! floor with speed. The drag makes that drop quasi-static: under gravity alone a damped
//! granule sinks at most at 1 / rate = 2 diameters per t0, and the contacts' kinetic energy
//! is taken out as the bed compacts, so it packs in place. Measured at 30 degrees with the old
//! constants (RMS about the mean, which the constants cannot fix): no drag 0.128 d (seed 0) and
//! 0.135 d (seed 1); drag 0.5 / t0 0.088 d and 0.104 d; 1 / t0 0.088-0.094 d; 2, 4, 8 / t0
//! 0.100, 0.103, 0.106 d.
//! Snug placement (per column, lifted only where granules would touch) gave 0.105 d at 30
//! degrees with the old constants; not adopted.

mod convert_support;

use convert_support::*;
use granterra_core::convert::ToGranulesOptions;
use granterra_core::convert::calibration::Calibration;

fn check(name: &str, rt: RoundTrip, rms_d: f64) {
    assert!(rt.granules > 500, "{name}: {} granules", rt.granules);
    assert!(
        rt.rms_d <= rms_d,
        "{name}: RMS height error {:.3} diameters > {rms_d} ({rt:?})",
        rt.rms_d
    );
    assert!(
        rt.volume_pct.abs() <= 1.0,
        "{name}: volume change {:.2}% ({rt:?})",
        rt.volume_pct
    );
}

fn flat() -> granterra_core::heightfield::Heightfield {
    flat_terrain()
}

#[test]
fn flat_round_trip_keeps_heights_and_volume() {
    let (rt, _, _) = round_trip(&flat());
    check("flat", rt, 0.1);
}

fn slope(deg: f32) -> granterra_core::heightfield::Heightfield {
    slope_terrain(deg)
}

#[test]
fn twenty_degree_slope_round_trip_keeps_heights_and_volume() {
    let (rt, _, _) = round_trip(&slope(20.0));
    check("slope 20", rt, 0.1);
}

#[test]
fn thirty_degree_slope_round_trip_keeps_heights_and_volume() {
    let (rt, _, _) = round_trip(&slope(30.0));
    check("slope 30", rt, 0.1);
}

/// A round trip without the settling drag, with its own constants ([`Calibration::undamped`]).
fn undamped_round_trip(hf: &granterra_core::heightfield::Heightfield) -> RoundTrip {
    let opts = ToGranulesOptions {
        calibration: Calibration::undamped(),
        ..Default::default()
    };
    round_trip_with(hf, &test_spec(), &opts, SETTLE_FRAMES).0
}

#[test]
#[ignore = "known failure: 0.116 diameters RMS (volume +1.22%); the default (with the settling drag) passes"]
fn thirty_degree_slope_round_trip_without_the_settling_drag_keeps_heights_and_volume() {
    check("undamped slope 30", undamped_round_trip(&slope(30.0)), 0.1);
}

#[test]
fn flat_round_trip_without_the_settling_drag_keeps_heights_and_volume() {
    check("undamped flat", undamped_round_trip(&flat()), 0.1);
}

#[test]
fn twenty_degree_slope_round_trip_without_the_settling_drag_keeps_heights_and_volume() {
    check("undamped slope 20", undamped_round_trip(&slope(20.0)), 0.1);
}

#[test]
fn rough_round_trip_without_the_settling_drag_keeps_heights_and_volume() {
    check("undamped rough", undamped_round_trip(&rough_terrain()), 0.1);
}

#[test]
fn rough_round_trip_keeps_heights_and_volume() {
    let hf0 = rough_terrain();
    // The paper's smoothing of the heights would cost this much on its own: the same filters
    // applied to the terrain itself. The splice smooths the change instead (the default
    // `Smoothing::Change`), which keeps the relief.
    let mut smoothed = hf0.clone();
    let rect = test_spec().rect(&hf0).unwrap();
    smoothed.gaussian_3x3(rect).unwrap();
    smoothed
        .gaussian_3x3_border(rect.grown_within(2, 21, 21), 4)
        .unwrap();
    let (g_rms, _) = rms_and_mean(&hf0, &smoothed, rect);
    println!(
        "rough: the 3x3 Gaussians of the heights alone give {:.3} diameters RMS",
        g_rms / f64::from(S)
    );
    let (rt, _, _) = round_trip(&hf0);
    check("rough", rt, 0.1);
}
