//! Shared set-ups of the conversion tests: heightfields, settling a converted patch with the
//! CPU stepper, error measures.

#![allow(dead_code)]

use glam::Vec3;
use granterra_core::convert::{GranulePatch, PatchSpec, ToGranulesOptions, to_granules};
use granterra_core::granular::{GranularSim, Material};
use granterra_core::heightfield::{Heightfield, Rect};

/// A heightfield of `n` x `n` samples at `cell` metres from a height function of world (x, z).
pub fn heightfield(n: usize, cell: f32, f: impl Fn(f32, f32) -> f32) -> Heightfield {
    let mut data = Vec::with_capacity(n * n);
    for z in 0..n {
        for x in 0..n {
            data.push(f(x as f32 * cell, z as f32 * cell));
        }
    }
    Heightfield::from_vec(n, n, cell, data).unwrap()
}

/// A converted patch settled with the CPU stepper: the sim and the frames it took.
pub struct Settled {
    /// The converted patch.
    pub patch: GranulePatch,
    /// The sim after settling.
    pub sim: GranularSim,
    /// Frames stepped.
    pub frames: u32,
    /// Whether it came to rest within the frame limit.
    pub at_rest: bool,
}

impl Settled {
    /// Particle world positions.
    pub fn world_positions(&self) -> Vec<Vec3> {
        self.sim
            .state()
            .particles
            .position
            .iter()
            .map(|p| self.patch.frame.to_world(p.truncate()))
            .collect()
    }
    /// World positions of the particles of the bodies `keep` accepts (by body centroid, world).
    pub fn world_positions_where(&self, keep: impl Fn(Vec3) -> bool) -> Vec<Vec3> {
        let st = self.sim.state();
        let mut out = Vec::new();
        for b in 0..st.bodies.len() {
            if !keep(self.patch.frame.to_world(st.bodies.position[b])) {
                continue;
            }
            let first = st.bodies.first_particle[b] as usize;
            let n = st.bodies.particle_count[b] as usize;
            for p in &st.particles.position[first..first + n] {
                out.push(self.patch.frame.to_world(p.truncate()));
            }
        }
        out
    }
}

/// Converts, uploads chunk by chunk and steps 20 ms frames until at rest (or `max_frames`).
pub fn convert_and_settle(
    hf: &Heightfield,
    spec: &PatchSpec,
    opts: &ToGranulesOptions,
    max_frames: u32,
) -> Settled {
    convert_and_settle_in(hf, spec, opts, max_frames, Material::default())
}

/// [`convert_and_settle`] in a given material (and its model).
pub fn convert_and_settle_in(
    hf: &Heightfield,
    spec: &PatchSpec,
    opts: &ToGranulesOptions,
    max_frames: u32,
    material: Material,
) -> Settled {
    let patch = to_granules(hf, spec, opts).unwrap();
    let mut sim = GranularSim::new(patch.sim_config(material)).unwrap();
    for chunk in &patch.chunks {
        for r in &chunk.granules {
            sim.add_granule(
                Vec3::from(r.position),
                glam::Quat::from_array(r.orientation),
                Vec3::ZERO,
                r.frozen != 0,
            )
            .unwrap();
        }
    }
    let mut frames = 0;
    let mut at_rest = false;
    while frames < max_frames {
        let st = sim.step_frame().unwrap();
        frames += 1;
        if st.at_rest {
            at_rest = true;
            break;
        }
    }
    Settled {
        patch,
        sim,
        frames,
        at_rest,
    }
}

/// RMS and mean of `b - a` over `rect`, metres.
pub fn rms_and_mean(a: &Heightfield, b: &Heightfield, rect: Rect) -> (f64, f64) {
    let (mut s2, mut s1, mut n) = (0.0f64, 0.0f64, 0usize);
    for z in rect.z0..rect.z1() {
        for x in rect.x0..rect.x1() {
            let d = f64::from(b.get(x, z) - a.get(x, z));
            s2 += d * d;
            s1 += d;
            n += 1;
        }
    }
    ((s2 / n as f64).sqrt(), s1 / n as f64)
}

/// Particle scale of the round-trip tests, metres.
pub const S: f32 = 0.25;
/// Frames a test patch settles for: the rendered surface of a flat bed stops sinking after
/// about 100 frames (see tests/convert_calibrate.rs), well before the rest detector fires.
pub const SETTLE_FRAMES: u32 = 100;

/// The test patch: 40 diameters square, 4 diameters deep, centred in a 20 m heightfield of
/// 1 m cells (the design's default cell size and a quarter-metre particle).
pub fn test_spec() -> PatchSpec {
    PatchSpec {
        center_m: [10.0, 10.0],
        size_m: 40.0 * S,
        particle_scale_m: S,
        depth_m: 4.0 * S,
    }
}

/// What a round trip measured, in particle diameters and percent.
#[derive(Debug, Clone, Copy)]
pub struct RoundTrip {
    /// RMS height error over the patch's samples, diameters.
    pub rms_d: f64,
    /// Mean height error over the patch's samples, diameters.
    pub mean_d: f64,
    /// Sand volume change over the patch and its border band, percent of the patch's sand.
    pub volume_pct: f64,
    /// Frames settled.
    pub frames: u32,
    /// Live granules.
    pub granules: usize,
}

/// Asserts a round trip's targets: more than 500 granules, an RMS height error of at most
/// `rms_d` diameters and the sand within 1%.
pub fn check_round_trip(name: &str, rt: RoundTrip, rms_d: f64) {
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

/// Sand volume change (cubic metres) from `a` to `b` over `rect`.
pub fn volume_change(a: &Heightfield, b: &Heightfield, rect: Rect) -> f64 {
    let c = f64::from(a.cell_size());
    let mut v = 0.0;
    for z in rect.z0..rect.z1() {
        for x in rect.x0..rect.x1() {
            v += f64::from(b.get(x, z) - a.get(x, z));
        }
    }
    v * c * c
}

/// Steps the settled patch on until it has stepped `frame` frames in all.
pub fn step_until(st: &mut Settled, frame: u32) {
    while st.frames < frame {
        let f = st.sim.step_frame().unwrap();
        st.frames += 1;
        st.at_rest |= f.at_rest;
    }
}

/// The settled patch `st` converted back into `hf0`: the RMS and mean error (metres) over the
/// patch's interior (two samples in from its edge), the heightfield and the splice's report.
pub fn interior_error(
    hf0: &Heightfield,
    spec: &PatchSpec,
    st: &Settled,
) -> (f64, f64, Heightfield, granterra_core::convert::SpliceReport) {
    use granterra_core::convert::{ToHeightfieldOptions, to_heightfield};
    let mut hf = hf0.clone();
    let r = to_heightfield(
        &mut hf,
        spec,
        &st.world_positions(),
        0.5 * spec.particle_scale_m,
        &ToHeightfieldOptions::default(),
    )
    .unwrap();
    let inner = Rect {
        x0: r.rect.x0 + 2,
        z0: r.rect.z0 + 2,
        w: r.rect.w - 4,
        h: r.rect.h - 4,
    };
    let (rms, mean) = rms_and_mean(hf0, &hf, inner);
    (rms, mean, hf, r)
}

/// Granules per unit area (diameters^-2) of a converted patch: every granule whose centroid
/// lies inside the patch, the frozen base included, over the columns' area (`column_spacing`
/// apart). The packing calibration's abscissa.
pub fn granules_per_area(st: &Settled, spec: &PatchSpec, column_spacing: f32) -> f64 {
    let (lo, hi) = (spec.min_m(), spec.max_m());
    let inside = st
        .patch
        .records()
        .filter(|r| {
            let w = st.patch.frame.to_world(Vec3::from(r.position));
            w.x > lo[0] && w.x < hi[0] && w.z > lo[1] && w.z < hi[1]
        })
        .count();
    inside as f64 / ((st.patch.columns[0] as f64 * column_spacing as f64).powi(2))
}

/// Heightfield -> granules -> settle -> heightfield on `hf0` with the test patch.
pub fn round_trip(hf0: &Heightfield) -> (RoundTrip, Heightfield, Settled) {
    round_trip_with(
        hf0,
        &test_spec(),
        &ToGranulesOptions::default(),
        SETTLE_FRAMES,
    )
}

/// [`round_trip`] with a given patch, conversion options and settling frames.
pub fn round_trip_with(
    hf0: &Heightfield,
    spec: &PatchSpec,
    opts: &ToGranulesOptions,
    frames: u32,
) -> (RoundTrip, Heightfield, Settled) {
    round_trip_in(hf0, spec, opts, frames, Material::default())
}

/// [`round_trip_with`] in a given material (and its model).
pub fn round_trip_in(
    hf0: &Heightfield,
    spec: &PatchSpec,
    opts: &ToGranulesOptions,
    frames: u32,
    material: Material,
) -> (RoundTrip, Heightfield, Settled) {
    let st = convert_and_settle_in(hf0, spec, opts, frames, material);
    let (rt, hf) = measure_round_trip(hf0, spec, &st);
    println!("{rt:?}");
    (rt, hf, st)
}

/// The settled patch `st` converted back into `hf0` over `spec`: the error against `hf0` and
/// the heightfield it gives.
pub fn measure_round_trip(
    hf0: &Heightfield,
    spec: &PatchSpec,
    st: &Settled,
) -> (RoundTrip, Heightfield) {
    use granterra_core::convert::{ToHeightfieldOptions, to_heightfield};
    let s = spec.particle_scale_m;
    let mut hf = hf0.clone();
    let r = to_heightfield(
        &mut hf,
        spec,
        &st.world_positions(),
        0.5 * s,
        &ToHeightfieldOptions::default(),
    )
    .unwrap();
    let (rms, mean) = rms_and_mean(hf0, &hf, r.rect);
    let sand = f64::from(spec.depth_m) * f64::from(spec.size_m).powi(2);
    let rt = RoundTrip {
        rms_d: rms / f64::from(s),
        mean_d: mean / f64::from(s),
        volume_pct: 100.0 * volume_change(hf0, &hf, r.blended) / sand,
        frames: st.frames,
        granules: st.patch.live,
    };
    (rt, hf)
}

/// The flat test terrain: 20 m of 1 m cells at 3 m.
pub fn flat_terrain() -> Heightfield {
    heightfield(21, 1.0, |_, _| 3.0)
}

/// A plane of `deg` degrees, falling along (0.8, 0.6).
pub fn slope_terrain(deg: f32) -> Heightfield {
    let t = deg.to_radians().tan();
    heightfield(21, 1.0, |x, z| 2.0 + t * (0.8 * x + 0.6 * z))
}

/// Bumps and hollows of up to 0.6 m (2.4 diameters) over 12-17 m: slopes up to about 15
/// degrees, curvature the 3x3 Gaussian keeps (it removes a few percent of such bumps).
pub fn rough_terrain() -> Heightfield {
    heightfield(21, 1.0, |x, z| {
        let tau = std::f32::consts::TAU;
        3.0 + 0.35 * (tau * x / 13.0 + 0.7).sin() * (tau * z / 17.0 + 0.3).cos()
            + 0.25 * (tau * (x - 0.6 * z) / 12.0 + 2.0).sin()
    })
}
