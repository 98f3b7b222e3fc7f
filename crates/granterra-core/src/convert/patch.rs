//! The patch: a square region of the heightfield at a particle scale, and its sim frame.

use glam::Vec3;

use super::{ConvertError, finite, positive};
use crate::heightfield::{Heightfield, Rect};

/// A square patch of terrain to convert (all metres).
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct PatchSpec {
    /// World (x, z) of the patch centre, metres.
    pub center_m: [f32; 2],
    /// Side of the square, metres.
    pub size_m: f32,
    /// Particle scale `s`: metres per sim unit, the particle diameter in metres.
    pub particle_scale_m: f32,
    /// Patch depth, metres: the bedrock lies this far below the heightfield.
    pub depth_m: f32,
}

impl PatchSpec {
    /// Lower (x, z) corner, metres.
    pub fn min_m(&self) -> [f32; 2] {
        let h = 0.5 * self.size_m;
        [self.center_m[0] - h, self.center_m[1] - h]
    }
    /// Upper (x, z) corner, metres.
    pub fn max_m(&self) -> [f32; 2] {
        let h = 0.5 * self.size_m;
        [self.center_m[0] + h, self.center_m[1] + h]
    }

    /// Refuses NaN, infinite, zero or negative numbers (naming the field) and a patch that does
    /// not lie inside the heightfield's extent.
    pub fn validate(&self, hf: &Heightfield) -> Result<(), ConvertError> {
        finite("patch.center_m[0]", self.center_m[0])?;
        finite("patch.center_m[1]", self.center_m[1])?;
        positive("patch.size_m", self.size_m)?;
        positive("patch.particle_scale_m", self.particle_scale_m)?;
        positive("patch.depth_m", self.depth_m)?;
        if self.size_m < 2.0 * self.particle_scale_m {
            return Err(ConvertError::InvalidParameter {
                field: "patch.size_m",
                value: f64::from(self.size_m),
                reason: "must be at least two particle diameters (patch.particle_scale_m)",
            });
        }
        let o = hf.origin();
        let e = hf.extent();
        let (lo, hi) = (self.min_m(), self.max_m());
        // A thousandth of a cell of slack for patches meant to end on the last sample.
        let eps = 1e-3 * hf.cell_size();
        let inside = lo[0] >= o[0] - eps
            && lo[1] >= o[1] - eps
            && hi[0] <= o[0] + e[0] + eps
            && hi[1] <= o[1] + e[1] + eps;
        if !inside {
            return Err(ConvertError::RegionOutside {
                x0: lo[0],
                x1: hi[0],
                z0: lo[1],
                z1: hi[1],
                hx0: o[0],
                hx1: o[0] + e[0],
                hz0: o[1],
                hz1: o[1] + e[1],
            });
        }
        Ok(())
    }

    /// The heightfield samples whose positions lie inside the patch square (edges included).
    pub fn rect(&self, hf: &Heightfield) -> Result<Rect, ConvertError> {
        self.validate(hf)?;
        let o = hf.origin();
        let c = f64::from(hf.cell_size());
        let (lo, hi) = (self.min_m(), self.max_m());
        let eps = 1e-6;
        let first =
            |v: f32, o: f32| ((f64::from(v) - f64::from(o)) / c - eps).ceil().max(0.0) as usize;
        let last = |v: f32, o: f32, n: usize| {
            (((f64::from(v) - f64::from(o)) / c + eps).floor().max(-1.0) as i64).min(n as i64 - 1)
        };
        let (x0, z0) = (first(lo[0], o[0]), first(lo[1], o[1]));
        let (x1, z1) = (last(hi[0], o[0], hf.width()), last(hi[1], o[1], hf.depth()));
        if x1 < x0 as i64 || z1 < z0 as i64 {
            return Err(ConvertError::NoSamples {
                size_m: self.size_m,
                cell_m: hf.cell_size(),
            });
        }
        Ok(Rect {
            x0,
            z0,
            w: x1 as usize + 1 - x0,
            h: z1 as usize + 1 - z0,
        })
    }
}

/// The sim frame of a patch: `world = origin_m + s * sim`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PatchFrame {
    /// World position of the sim origin: the patch's lower x/z corner, at the lowest bedrock
    /// height under the patch and its boundary ring, metres.
    pub origin_m: Vec3,
    /// Particle scale `s`, metres per sim unit.
    pub scale_m: f32,
}

impl PatchFrame {
    /// World position (metres) of a sim position.
    #[inline]
    pub fn to_world(&self, sim: Vec3) -> Vec3 {
        self.origin_m + sim * self.scale_m
    }
    /// Sim position of a world position (metres).
    #[inline]
    pub fn to_sim(&self, world: Vec3) -> Vec3 {
        (world - self.origin_m) / self.scale_m
    }
}

impl PatchFrame {
    /// World positions (metres) of sim positions, as read back from a backend.
    pub fn positions_to_world(&self, sim: &[[f32; 3]]) -> Vec<Vec3> {
        sim.iter().map(|&p| self.to_world(Vec3::from(p))).collect()
    }
    /// Particle radius in metres (half the particle scale).
    pub fn radius_m(&self) -> f32 {
        0.5 * self.scale_m
    }
}
