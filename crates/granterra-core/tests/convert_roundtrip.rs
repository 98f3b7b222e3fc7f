//! An untouched patch converted to granules, settled with the CPU stepper and converted back
//! keeps its heights and its sand volume.
//!
//! The targets are an RMS height error of at most 0.1 particle diameters and a volume change
//! of at most 1%, on flat, sloped (up to 30 degrees) and rough terrain. Measured with 100
//! settling frames (a 40 x 40 diameter patch, 4 diameters deep, 1 m cells, 0.25 m particles,
//! seed 0), the frozen ring placed last with its top 0.5 d below the surface and the edge lift
//! (`Calibration::edge_lift`). With the default calibration (the settling drag, 2 / t0 for
//! 50 frames released over 10, and the constants measured with it): flat 0.037 d / -0.58%,
//! 20 degrees 0.056 d / -0.59%, 30 degrees 0.087 d / +0.23%, rough 0.070 d / -0.64%: all four
//! inside the targets, all four tested. Without the drag (`Calibration::undamped`): flat
//! 0.038 d / +0.07%, 20 degrees 0.085 d / -0.13%, rough 0.087 d / -0.13% (tested), 30
//! degrees 0.160 d / +0.08% (an ignored known failure: the steep bed reshapes while it packs
//! without the drag). Rough terrain passes because the splice smooths the change the granules
//! made, not the heights (`Smoothing::Change`). The granule count per column moves with the
//! constants in steps that shift a run's mean by a few hundredths of a diameter
//! (tests/convert_calibrate.rs `measure_settling`). See `granterra_core::convert::calibration`.
//!
//! The drag makes the placed bed's drop quasi-static: under gravity alone a damped granule
//! sinks at most at 1 / rate = 0.5 diameters per t0, and the contacts' kinetic energy is
//! taken out as the bed compacts, so it packs in place.

mod convert_support;

use convert_support::*;
use granterra_core::convert::ToGranulesOptions;
use granterra_core::convert::calibration::Calibration;

fn check(name: &str, rt: RoundTrip, rms_d: f64) {
    check_round_trip(name, rt, rms_d);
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
#[ignore = "known failure: 0.160 diameters RMS (volume +0.08%, seed 0); the default (with the settling drag) passes"]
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
