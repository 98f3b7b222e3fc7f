//! Measures the packing constants of `granterra_core::convert::calibration` (ignored: run with
//! `cargo test -p granterra-core --test convert_calibrate -- --ignored --nocapture`).
//!
//! Flat patches of two depths are stacked with the current calibration, settled with the CPU
//! stepper and converted back after 25, 50, 100 and 200 frames; the rendered surface height
//! above the bedrock against the granules per unit area gives the settled volume per granule
//! (slope) and the surface offset (intercept).

mod convert_support;

use convert_support::*;
use glam::Vec3;
use granterra_core::convert::{PatchSpec, ToGranulesOptions, ToHeightfieldOptions, to_heightfield};
use granterra_core::heightfield::Rect;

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
        let opts = ToGranulesOptions::default();
        let mut st = convert_and_settle(&hf0, &spec, &opts, 0);
        let a = opts.calibration.column_spacing;
        // Every granule inside the patch counts, the frozen base included.
        let (lo, hi) = (spec.min_m(), spec.max_m());
        let inside = st
            .patch
            .records()
            .filter(|r| {
                let w = st.patch.frame.to_world(Vec3::from(r.position));
                w.x > lo[0] && w.x < hi[0] && w.z > lo[1] && w.z < hi[1]
            })
            .count();
        let n_per_area = inside as f64 / ((st.patch.columns[0] as f64 * a as f64).powi(2));
        let t = std::time::Instant::now();
        for (k, &cp) in checkpoints.iter().enumerate() {
            while st.frames < cp {
                let f = st.sim.step_frame().unwrap();
                st.frames += 1;
                st.at_rest |= f.at_rest;
            }
            let mut hf = hf0.clone();
            let pos: Vec<Vec3> = st.world_positions();
            let r = to_heightfield(
                &mut hf,
                &spec,
                &pos,
                0.5 * s,
                &ToHeightfieldOptions::default(),
            )
            .unwrap();
            let inner = Rect {
                x0: r.rect.x0 + 2,
                z0: r.rect.z0 + 2,
                w: r.rect.w - 4,
                h: r.rect.h - 4,
            };
            let (rms, mean) = rms_and_mean(&hf0, &hf, inner);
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
