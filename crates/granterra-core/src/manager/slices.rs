//! Conversion work cut so that no update does more than its budget: the revert's depth image
//! rasterised in bands of rows ([`SlicedDepthRender`]), heightfield -> granules on a worker
//! thread ([`GranulesJob`]), and the bookkeeping of one update's budget ([`SliceBudget`]).

use std::thread::JoinHandle;
use std::time::Instant;

use glam::Vec3;
use rayon::prelude::*;

use super::budget::ConversionBudget;
use super::workers::panic_message;
use crate::convert::{
    ConvertError, DepthImage, GranulePatch, OrthoCamera, PatchSpec, ToGranulesOptions,
    rasterise_rows, sorted_by_z, to_granules,
};
use crate::heightfield::Heightfield;

/// Rows of the depth image in one band: the smallest slice of a revert's rasterising (the
/// same banding as [`crate::convert::depth_render`]'s parallel tasks).
pub const DEPTH_BAND_ROWS: usize = 8;

/// A depth render of particles that can be done a few bands of rows at a time.
///
/// Every pixel gets exactly the value [`crate::convert::depth_render`] gives it (the same
/// pixel centres, coverage test and depth formula; a pixel's value is the minimum over the
/// particles covering it, which does not depend on the order), so the finished image is
/// bit-identical to a whole render, however it was sliced.
#[derive(Debug, Clone)]
pub struct SlicedDepthRender {
    positions: Vec<Vec3>,
    radius_m: f32,
    camera: OrthoCamera,
    width: usize,
    height: usize,
    // Particles sorted by z and their z, so a band finds its particles by binary search.
    order: Vec<u32>,
    zs: Vec<f32>,
    depth: Vec<f32>,
    next_band: usize,
}

impl SlicedDepthRender {
    /// Prepares the render of `positions` (world, metres, radius `radius_m`) into a `width` x
    /// `height` image seen by `camera` (sorting the particles by z); nothing is drawn yet.
    /// Errors as [`crate::convert::depth_render`]: a bad camera or size, a non-positive
    /// radius, a non-finite position.
    pub fn new(
        positions: Vec<Vec3>,
        radius_m: f32,
        camera: OrthoCamera,
        width: u32,
        height: u32,
    ) -> Result<Self, ConvertError> {
        camera.validate()?;
        for (field, v) in [("resolution[0]", width), ("resolution[1]", height)] {
            if v == 0 || v > 16_384 {
                return Err(ConvertError::InvalidParameter {
                    field,
                    value: f64::from(v),
                    reason: "must be 1 to 16384 pixels",
                });
            }
        }
        if !(radius_m.is_finite() && radius_m > 0.0) {
            return Err(ConvertError::InvalidParameter {
                field: "radius_m",
                value: f64::from(radius_m),
                reason: "must be positive and finite",
            });
        }
        if let Some(index) = positions.iter().position(|p| !p.is_finite()) {
            return Err(ConvertError::NonFiniteParticle { index });
        }
        let (order, zs) = sorted_by_z(&positions);
        let (w, h) = (width as usize, height as usize);
        Ok(Self {
            positions,
            radius_m,
            camera,
            width: w,
            height: h,
            order,
            zs,
            depth: vec![1.0; w * h],
            next_band: 0,
        })
    }

    /// Bands of [`DEPTH_BAND_ROWS`] rows in the image (the last may be shorter).
    pub fn bands(&self) -> usize {
        self.height.div_ceil(DEPTH_BAND_ROWS)
    }

    /// Bands drawn so far.
    pub fn bands_done(&self) -> usize {
        self.next_band
    }

    /// Whether every band is drawn.
    pub fn is_done(&self) -> bool {
        self.next_band >= self.bands()
    }

    /// Draws the next `bands` bands (in parallel) and returns the rows drawn (0 once done).
    pub fn render_bands(&mut self, bands: usize) -> usize {
        let end = self.next_band.saturating_add(bands).min(self.bands());
        if end <= self.next_band {
            return 0;
        }
        let w = self.width;
        let band_px = w * DEPTH_BAND_ROWS;
        let first = self.next_band;
        let row0 = first * DEPTH_BAND_ROWS;
        let row1 = (end * DEPTH_BAND_ROWS).min(self.height);
        let camera = &self.camera;
        let px = camera.pixel_size(self.width as u32, self.height as u32);
        let r = self.radius_m;
        let (positions, order, zs) = (&self.positions, &self.order, &self.zs);
        self.depth[row0 * w..row1 * w]
            .par_chunks_mut(band_px)
            .enumerate()
            .for_each(|(k, rows)| {
                let j0 = (first + k) * DEPTH_BAND_ROWS;
                rasterise_rows(camera, px, r, positions, order, zs, w, j0, rows);
            });
        self.next_band = end;
        row1 - row0
    }

    /// The image, once every band is drawn (bands not drawn read 1: nothing there).
    pub fn into_image(self) -> DepthImage {
        DepthImage {
            width: self.width as u32,
            height: self.height as u32,
            camera: self.camera,
            depth: self.depth,
        }
    }
}

/// Heightfield -> granules running on a worker thread.
#[derive(Debug)]
pub(super) struct GranulesJob {
    handle: JoinHandle<Result<GranulePatch, ConvertError>>,
}

impl GranulesJob {
    /// Starts [`to_granules`] over `hf` (a copy the thread owns).
    pub(super) fn spawn(
        hf: Heightfield,
        spec: PatchSpec,
        opts: ToGranulesOptions,
    ) -> std::io::Result<Self> {
        let handle = std::thread::Builder::new()
            .name("granterra-to-granules".into())
            .spawn(move || to_granules(&hf, &spec, &opts))?;
        Ok(Self { handle })
    }

    /// Whether the result is ready (taking it will not block).
    pub(super) fn is_finished(&self) -> bool {
        self.handle.is_finished()
    }

    /// The result (blocks until the thread ends); a panic there is an error naming it.
    pub(super) fn take(self) -> Result<GranulePatch, String> {
        match self.handle.join() {
            Ok(r) => r.map_err(|e| format!("to granules: {e}")),
            Err(payload) => Err(format!(
                "to granules: the worker thread panicked: {}",
                panic_message(payload.as_ref())
            )),
        }
    }
}

/// What is left of one update's conversion budget.
#[derive(Debug)]
pub(super) struct SliceBudget {
    ms_left: Option<f64>,
    particle_substeps_left: Option<u64>,
    rows_left: Option<u32>,
    /// Whether settling took a substep / rasterising drew a band this update (each kind makes
    /// its smallest step once even where the budget is spent).
    pub(super) settled_some: bool,
    pub(super) drew_some: bool,
}

impl SliceBudget {
    pub(super) fn new(b: &ConversionBudget) -> Self {
        Self {
            ms_left: b.ms,
            particle_substeps_left: b.settle_particle_substeps,
            rows_left: b.revert_rows,
            settled_some: false,
            drew_some: false,
        }
    }

    /// Whether a wall-time budget applies (slices are then cut one step at a time).
    pub(super) fn timed(&self) -> bool {
        self.ms_left.is_some()
    }

    fn time_left(&self) -> bool {
        self.ms_left.is_none_or(|ms| ms > 0.0)
    }

    /// Substeps a settling patch of `particles` particles may take now (at most `cap`).
    pub(super) fn settle_allowance(&self, particles: usize, cap: u64) -> u64 {
        let mut n = cap;
        if let Some(left) = self.particle_substeps_left {
            n = n.min(left / particles.max(1) as u64);
        }
        if !self.time_left() {
            n = 0;
        }
        if n == 0 && !self.settled_some {
            n = 1;
        }
        if self.timed() { n.min(1) } else { n }.min(cap)
    }

    /// Books `substeps` substeps of `particles` particles that took `started`'s elapsed time.
    pub(super) fn spend_settle(&mut self, particles: usize, substeps: u32, started: Instant) {
        if substeps > 0 {
            self.settled_some = true;
        }
        if let Some(left) = &mut self.particle_substeps_left {
            *left = left.saturating_sub(particles as u64 * u64::from(substeps));
        }
        self.spend_ms(started);
    }

    /// Bands a reverting patch may draw now.
    pub(super) fn band_allowance(&self) -> usize {
        let mut n = usize::MAX;
        if let Some(rows) = self.rows_left {
            n = rows as usize / DEPTH_BAND_ROWS;
        }
        if !self.time_left() {
            n = 0;
        }
        if n == 0 && !self.drew_some {
            n = 1;
        }
        if self.timed() {
            // Bands go in groups of the worker count, the time checked between groups.
            n.min(rayon::current_num_threads().max(1))
        } else {
            n
        }
    }

    /// Books `rows` rows drawn in `started`'s elapsed time.
    pub(super) fn spend_rows(&mut self, rows: usize, started: Instant) {
        if rows > 0 {
            self.drew_some = true;
        }
        if let Some(left) = &mut self.rows_left {
            *left = left.saturating_sub(rows as u32);
        }
        self.spend_ms(started);
    }

    fn spend_ms(&mut self, started: Instant) {
        if let Some(ms) = &mut self.ms_left {
            *ms -= started.elapsed().as_secs_f64() * 1e3;
        }
    }
}
