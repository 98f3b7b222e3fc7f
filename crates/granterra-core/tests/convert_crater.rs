//! Edits made in the particles reach the heightfield: a crater dug by removing granules
//! appears at its depth, and a patch that sank is blended into the terrain at its border.

mod convert_support;

use std::sync::OnceLock;

use convert_support::*;
use glam::Vec3;
use granterra_core::convert::calibration::Calibration;
use granterra_core::convert::{ToHeightfieldOptions, to_heightfield};
use granterra_core::heightfield::Heightfield;

const SURFACE: f32 = 3.0;

/// One flat patch settled once for all tests of this file.
fn settled() -> &'static (Heightfield, Settled) {
    static CELL: OnceLock<(Heightfield, Settled)> = OnceLock::new();
    CELL.get_or_init(|| {
        let hf0 = heightfield(21, 1.0, |_, _| SURFACE);
        let st = convert_and_settle(&hf0, &test_spec(), &Default::default(), SETTLE_FRAMES);
        (hf0, st)
    })
}

#[test]
fn a_crater_dug_in_the_particles_appears_in_the_heightfield() {
    let (hf0, st) = settled();
    let centre = Vec3::new(10.0, 0.0, 10.0);
    let radius = 6.0 * S; // 1.5 m
    let cut = SURFACE - 3.0 * S; // 3 diameters deep
    let in_crater = |c: Vec3| {
        let d = Vec3::new(c.x - centre.x, 0.0, c.z - centre.z).length();
        d < radius && c.y > cut
    };
    let all = st.world_positions();
    let kept = st.world_positions_where(|c| !in_crater(c));
    let removed_granules = (all.len() - kept.len()) / 4;
    assert!(removed_granules > 50, "{removed_granules} granules removed");
    let splice = |particles: &[Vec3]| {
        let mut hf = hf0.clone();
        let r = to_heightfield(
            &mut hf,
            &test_spec(),
            particles,
            0.5 * S,
            &ToHeightfieldOptions::default(),
        )
        .unwrap();
        (hf, r)
    };
    // The bed spliced back whole, against which the crater's volume is taken: the round trip's
    // own volume error (up to 1% of the patch's sand) is not the crater's.
    let (whole, _) = splice(&all);
    let (hf, r) = splice(&kept);
    let h_centre = hf.get(10, 10);
    println!(
        "crater: centre at {h_centre:.3} m (cut at {cut:.3} m), {removed_granules} granules removed"
    );
    // The floor of the crater: the cut plus at most a granule's reach of the ones below it.
    assert!(
        h_centre > cut - 0.25 * S && h_centre < cut + 1.0 * S,
        "crater floor {h_centre} m, cut at {cut} m"
    );
    // Far from the crater (beyond its rim and the Gaussian's reach) the terrain is untouched.
    for &(x, z) in &[
        (5usize, 5usize),
        (15, 5),
        (5, 15),
        (15, 15),
        (10, 5),
        (5, 10),
    ] {
        let d = hf.get(x, z) - hf0.get(x, z);
        assert!(d.abs() < 0.35 * S, "sample ({x}, {z}) moved by {d} m");
    }
    // The volume lost is the removed granules' share of the settled bed, plus the layer their
    // tops made over the crater's floor (the rendered surface stands `surface_offset` above
    // the bulk, and the floor's granules stand above the cut by about as much): so the
    // granules' share, within 30%.
    let lost = -volume_change(&whole, &hf, r.blended);
    let cal = Calibration::default();
    let expected =
        removed_granules as f64 * f64::from(cal.volume_per_granule) * f64::from(S).powi(3);
    println!(
        "crater volume {lost:.4} m^3, expected {expected:.4} m^3 (whole bed's own change {:.4} m^3)",
        volume_change(hf0, &whole, r.blended)
    );
    assert!(
        (lost / expected - 1.0).abs() < 0.3,
        "crater volume {lost} m^3, expected {expected} m^3"
    );
}

/// Largest step across the patch's lower-x edge and the largest steps next to it, metres.
fn seam_steps(hf: &Heightfield, x0: usize, zs: std::ops::Range<usize>) -> (f32, f32) {
    let (mut seam, mut next) = (0.0f32, 0.0f32);
    for z in zs {
        let h = |x: usize| hf.get(x, z);
        seam = seam.max((h(x0) - h(x0 - 1)).abs());
        next = next
            .max((h(x0 + 1) - h(x0)).abs())
            .max((h(x0 - 1) - h(x0 - 2)).abs());
    }
    (seam, next)
}

#[test]
fn a_sunken_patch_is_blended_at_its_border() {
    let (hf0, st) = settled();
    // The whole bed one diameter lower, as after compaction by a heavy object.
    let sunk: Vec<Vec3> = st
        .world_positions()
        .iter()
        .map(|p| *p - Vec3::Y * S)
        .collect();
    let splice = |ring: usize| {
        let mut hf = hf0.clone();
        let opts = ToHeightfieldOptions {
            border_ring: ring,
            ..Default::default()
        };
        let r = to_heightfield(&mut hf, &test_spec(), &sunk, 0.5 * S, &opts).unwrap();
        (hf, r)
    };
    let (hard, r) = splice(0);
    let (soft, rb) = splice(ToHeightfieldOptions::default().border_ring);
    assert!(
        rb.blended.w > r.rect.w,
        "the blend reaches outside the patch"
    );
    let rows = r.rect.z0 + 3..r.rect.z1() - 3;
    let (hard_seam, _) = seam_steps(&hard, r.rect.x0, rows.clone());
    let (soft_seam, soft_next) = seam_steps(&soft, r.rect.x0, rows);
    println!(
        "seam step: unblended {hard_seam:.3} m, blended {soft_seam:.3} m, next to it {soft_next:.3} m"
    );
    assert!(
        hard_seam > 0.5 * S,
        "the sunken patch makes a step ({hard_seam} m)"
    );
    assert!(
        soft_seam < 0.65 * hard_seam,
        "blend: {soft_seam} m vs {hard_seam} m unblended"
    );
    // One 3x3 pass spreads a step over four samples; on an ideal step the middle one is 1.4
    // times its neighbours (7/16 against 5/16), where the unblended step stands alone.
    let (_, hard_next) = seam_steps(&hard, r.rect.x0, r.rect.z0 + 3..r.rect.z1() - 3);
    println!("neighbouring steps: unblended {hard_next:.3} m, blended {soft_next:.3} m");
    assert!(
        soft_seam < 2.0 * soft_next,
        "the blended seam step {soft_seam} m stands out of its neighbours' {soft_next} m"
    );
    assert!(soft_seam / soft_next < 0.75 * hard_seam / hard_next.max(1e-6));
}
