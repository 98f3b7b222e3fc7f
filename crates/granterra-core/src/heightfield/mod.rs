//! The authoritative CPU heightfield: an `f32` grid of heights in metres.
//!
//! Samples are indexed `(x, z)`; rows run along `z`, so sample `(x, z)` lives at
//! `data[z * width + x]` and sits at world position
//! `(origin[0] + x * cell_size, height, origin[1] + z * cell_size)`.
//! Every write marks a dirty rectangle that the renderer consumes (see [`Heightfield::take_dirty`]).
//!
//! - [`io`]: [`load`] 8/16-bit greyscale PNG, float TIFF and `.npy`; [`save_npy`],
//!   [`save_png16`], [`save_tiff_f32`] (written to a temporary file, then renamed).
//! - sampling: [`Heightfield::sample_bilinear`], [`Heightfield::gradient_at`],
//!   [`Heightfield::normal_at`] in world coordinates, clamped at the edges.
//! - regions: [`Heightfield::read_region`], [`Heightfield::write_region`], the paper's 3x3
//!   Gaussian over a region ([`Heightfield::gaussian_3x3`]) or its border ring only
//!   ([`Heightfield::gaussian_3x3_border`]), volumes ([`Heightfield::volume_above`],
//!   [`Heightfield::region_volume`]).
//! - [`mod@generate`]: seeded fBm, dunes, ridges, slope and flat terrains from a
//!   [`GeneratorSpec`].

mod dirty;
pub mod generate;
pub mod io;
pub(crate) mod npy;
mod region;
mod sample;

pub use dirty::{DirtyTracker, Rect};
pub use generate::{GeneratorKind, GeneratorSpec, NoiseKind, generate};
pub use io::{LoadOptions, load, save_npy, save_png16, save_tiff_f32};
pub use region::GAUSSIAN_3X3;
pub use sample::HeightWindow;

use std::path::PathBuf;

/// Errors of the heightfield subsystem.
#[derive(Debug, thiserror::Error)]
pub enum HeightfieldError {
    /// A grid dimension is zero or too large to allocate sensibly.
    #[error("invalid heightfield size {width} x {depth}: {reason}")]
    InvalidSize {
        /// Samples along x.
        width: usize,
        /// Samples along z.
        depth: usize,
        /// Why it is refused.
        reason: &'static str,
    },
    /// The cell size is not a positive finite number.
    #[error("invalid cell size {0}: must be positive and finite")]
    InvalidCellSize(f32),
    /// A height is NaN or infinite.
    #[error("non-finite height at sample ({x}, {z})")]
    NonFinite {
        /// Sample x index.
        x: usize,
        /// Sample z index.
        z: usize,
    },
    /// A data buffer does not match the grid.
    #[error("data length {got} does not match {width} x {depth}")]
    LengthMismatch {
        /// Provided length.
        got: usize,
        /// Samples along x.
        width: usize,
        /// Samples along z.
        depth: usize,
    },
    /// A rectangle does not lie inside the grid.
    #[error("region {0:?} lies outside the {1} x {2} heightfield")]
    RegionOutside(Rect, usize, usize),
    /// Data handed to a region write does not match the rectangle.
    #[error("region {rect:?} needs {expected} heights, got {got}")]
    RegionLength {
        /// The rectangle written.
        rect: Rect,
        /// `rect.w * rect.h`.
        expected: usize,
        /// Provided length.
        got: usize,
    },
    /// A heightmap file does not exist.
    #[error("{}: heightmap file not found", path.display())]
    NotFound {
        /// The file.
        path: PathBuf,
    },
    /// Reading or writing a file failed at the operating-system level.
    #[error("{}: cannot {op}: {source}", path.display())]
    Io {
        /// The file.
        path: PathBuf,
        /// What was attempted ("read", "write", "rename into place", …).
        op: &'static str,
        /// The underlying error.
        source: std::io::Error,
    },
    /// The file's extension names no supported heightmap format.
    #[error(
        "{}: unknown heightmap extension (expected .png, .tif, .tiff or .npy)",
        path.display()
    )]
    UnknownExtension {
        /// The file.
        path: PathBuf,
    },
    /// The file is corrupt or truncated.
    #[error("{}: cannot decode: {reason}", path.display())]
    Decode {
        /// The file.
        path: PathBuf,
        /// What is wrong with it.
        reason: String,
    },
    /// The file is well formed but holds a kind of image or array granterra does not read
    /// (bit depth, colour type, dtype, memory order, dimensionality).
    #[error("{}: unsupported heightmap: {reason}", path.display())]
    Unsupported {
        /// The file.
        path: PathBuf,
        /// What is unsupported, and what is accepted instead.
        reason: String,
    },
    /// The file's header declares a grid size that is refused (checked before any allocation).
    #[error("{}: invalid heightmap size {width} x {depth}: {reason}", path.display())]
    FileSize {
        /// The file.
        path: PathBuf,
        /// Samples along x (columns) declared by the header.
        width: u64,
        /// Samples along z (rows) declared by the header.
        depth: u64,
        /// Why it is refused.
        reason: &'static str,
    },
    /// The file holds a NaN or infinite height.
    #[error("{}: non-finite height {value} at sample ({x}, {z})", path.display())]
    FileNonFinite {
        /// The file.
        path: PathBuf,
        /// Sample x index (column).
        x: usize,
        /// Sample z index (row).
        z: usize,
        /// The offending value.
        value: f64,
    },
    /// Encoding a heightmap for writing failed.
    #[error("{}: cannot encode: {reason}", path.display())]
    Encode {
        /// The file.
        path: PathBuf,
        /// What went wrong.
        reason: String,
    },
    /// An option of loading, saving or generation is out of range.
    #[error("invalid {field}: {reason}")]
    InvalidOption {
        /// The option, named as in the scene file (e.g. `height_range_m`, `octaves`).
        field: &'static str,
        /// Why it is refused and what is accepted.
        reason: String,
    },
}

/// Largest accepted number of samples along one axis (65,536: 64 km at 1 m cells).
pub const MAX_SIDE: usize = 65_536;
/// Largest accepted number of samples in total (2^28, 1 GiB of `f32`).
pub const MAX_SAMPLES: usize = 1 << 28;

/// A regular grid of heights (metres), the source of truth of the terrain.
#[derive(Debug, Clone)]
pub struct Heightfield {
    width: usize,
    depth: usize,
    cell_size: f32,
    origin: [f32; 2],
    data: Vec<f32>,
    dirty: DirtyTracker,
}

impl Heightfield {
    /// A flat heightfield of `width` x `depth` samples at height 0.
    pub fn new(width: usize, depth: usize, cell_size: f32) -> Result<Self, HeightfieldError> {
        Self::from_vec(
            width,
            depth,
            cell_size,
            vec![0.0; checked_len(width, depth)?],
        )
    }

    /// A heightfield over existing heights (`data[z * width + x]`). Refuses NaN and infinities.
    pub fn from_vec(
        width: usize,
        depth: usize,
        cell_size: f32,
        data: Vec<f32>,
    ) -> Result<Self, HeightfieldError> {
        let len = checked_len(width, depth)?;
        if !(cell_size.is_finite() && cell_size > 0.0) {
            return Err(HeightfieldError::InvalidCellSize(cell_size));
        }
        if data.len() != len {
            return Err(HeightfieldError::LengthMismatch {
                got: data.len(),
                width,
                depth,
            });
        }
        if let Some(i) = data.iter().position(|h| !h.is_finite()) {
            return Err(HeightfieldError::NonFinite {
                x: i % width,
                z: i / width,
            });
        }
        Ok(Self {
            width,
            depth,
            cell_size,
            origin: [0.0, 0.0],
            data,
            dirty: DirtyTracker::default(),
        })
    }

    /// Samples along x.
    pub fn width(&self) -> usize {
        self.width
    }
    /// Samples along z.
    pub fn depth(&self) -> usize {
        self.depth
    }
    /// Distance between neighbouring samples, metres.
    pub fn cell_size(&self) -> f32 {
        self.cell_size
    }
    /// World (x, z) of sample (0, 0), metres.
    pub fn origin(&self) -> [f32; 2] {
        self.origin
    }
    /// Moves the grid in the world.
    pub fn set_origin(&mut self, origin: [f32; 2]) {
        self.origin = origin;
    }
    /// World extent along x and z, metres (`(width - 1) * cell_size`, …).
    pub fn extent(&self) -> [f32; 2] {
        [
            (self.width.saturating_sub(1)) as f32 * self.cell_size,
            (self.depth.saturating_sub(1)) as f32 * self.cell_size,
        ]
    }
    /// Lowest and highest height, metres.
    pub fn height_range(&self) -> [f32; 2] {
        self.data
            .iter()
            .fold([f32::INFINITY, f32::NEG_INFINITY], |[lo, hi], &h| {
                [lo.min(h), hi.max(h)]
            })
    }
    /// All heights, rows along z.
    pub fn data(&self) -> &[f32] {
        &self.data
    }
    /// Height of sample (x, z). Panics when out of range.
    #[inline]
    pub fn get(&self, x: usize, z: usize) -> f32 {
        self.data[z * self.width + x]
    }
    /// Height of sample (x, z) with the indices clamped to the grid.
    #[inline]
    pub fn get_clamped(&self, x: i64, z: i64) -> f32 {
        let x = x.clamp(0, self.width as i64 - 1) as usize;
        let z = z.clamp(0, self.depth as i64 - 1) as usize;
        self.data[z * self.width + x]
    }
    /// Sets one sample and marks it dirty.
    pub fn set(&mut self, x: usize, z: usize, h: f32) {
        self.data[z * self.width + x] = h;
        self.dirty.mark(Rect {
            x0: x,
            z0: z,
            w: 1,
            h: 1,
        });
    }
    /// Mutable access to all heights; the whole grid is marked dirty.
    pub fn data_mut(&mut self) -> &mut [f32] {
        self.dirty.mark(self.full_rect());
        &mut self.data
    }
    /// The rectangle covering the whole grid.
    pub fn full_rect(&self) -> Rect {
        Rect {
            x0: 0,
            z0: 0,
            w: self.width,
            h: self.depth,
        }
    }
    /// Marks a rectangle as edited; the part outside the grid is ignored.
    pub fn mark_dirty(&mut self, rect: Rect) {
        let x0 = rect.x0.min(self.width);
        let z0 = rect.z0.min(self.depth);
        let x1 = rect.x0.saturating_add(rect.w).min(self.width);
        let z1 = rect.z0.saturating_add(rect.h).min(self.depth);
        self.dirty.mark(Rect {
            x0,
            z0,
            w: x1 - x0,
            h: z1 - z0,
        });
    }
    /// Takes the rectangles edited since the last call (merged, inside the grid).
    pub fn take_dirty(&mut self) -> Vec<Rect> {
        self.dirty.take()
    }
    /// Whether any edit is pending.
    pub fn has_dirty(&self) -> bool {
        !self.dirty.is_empty()
    }
}

fn checked_len(width: usize, depth: usize) -> Result<usize, HeightfieldError> {
    match size_problem(width as u64, depth as u64) {
        Some(reason) => Err(HeightfieldError::InvalidSize {
            width,
            depth,
            reason,
        }),
        None => Ok(width * depth),
    }
}

/// Why a `width` x `depth` grid is refused, or `None` when it is accepted.
pub(crate) fn size_problem(width: u64, depth: u64) -> Option<&'static str> {
    if width == 0 || depth == 0 {
        Some("a side is zero")
    } else if width < 2 || depth < 2 {
        Some("at least 2 x 2 samples are needed")
    } else if width > MAX_SIDE as u64 || depth > MAX_SIDE as u64 {
        Some("a side exceeds 65536 samples")
    } else if width.saturating_mul(depth) > MAX_SAMPLES as u64 {
        Some("more than 2^28 samples")
    } else {
        None
    }
}
