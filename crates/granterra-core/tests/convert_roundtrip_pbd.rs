//! The conversion round trips of tests/convert_roundtrip.rs in the position-based model
//! (`material.model = "pbd"`): an untouched patch converted to granules, settled and
//! converted back keeps its heights (RMS error at most 0.1 particle diameters) and its sand
//! volume (within 1%), on flat, sloped (20 and 30 degrees) and rough terrain. The same patch,
//! seed and settling frames (100, or rest) as the DEM's tests, with the packing constants
//! measured in the position-based settling (`Calibration::position_based`; with the DEM's
//! constants the bed stood 0.04-0.13 d high and the sand grew 1.25-4.04%). Seed 0: flat
//! 0.048 d / -0.91%, 20 degrees 0.047 / -0.52%, 30 degrees 0.058 / -0.73%, rough 0.066 /
//! -0.32%; the DEM's figures stand beside these in docs/pbd-model.md.

mod convert_support;

use convert_support::*;
use granterra_core::convert::ToGranulesOptions;
use granterra_core::convert::calibration::Calibration;
use granterra_core::granular::{GranularModel, Material};
use granterra_core::heightfield::Heightfield;

fn round_trip_pbd(hf0: &Heightfield) -> RoundTrip {
    let material = Material {
        model: GranularModel::Pbd,
        ..Material::default()
    };
    let opts = ToGranulesOptions {
        calibration: Calibration::for_model(material.model),
        ..Default::default()
    };
    round_trip_in(hf0, &test_spec(), &opts, SETTLE_FRAMES, material).0
}

fn check(name: &str, rt: RoundTrip) {
    check_round_trip(name, rt, 0.1);
}

#[test]
fn flat_round_trip_keeps_heights_and_volume_in_the_position_based_model() {
    check("flat", round_trip_pbd(&flat_terrain()));
}

#[test]
fn twenty_degree_slope_round_trip_keeps_heights_and_volume_in_the_position_based_model() {
    check("slope 20", round_trip_pbd(&slope_terrain(20.0)));
}

#[test]
fn thirty_degree_slope_round_trip_keeps_heights_and_volume_in_the_position_based_model() {
    check("slope 30", round_trip_pbd(&slope_terrain(30.0)));
}

#[test]
fn rough_round_trip_keeps_heights_and_volume_in_the_position_based_model() {
    check("rough", round_trip_pbd(&rough_terrain()));
}
