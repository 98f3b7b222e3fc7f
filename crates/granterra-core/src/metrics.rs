//! Per-frame metrics (`metrics.csv`), the event log (`events.jsonl`) and run summaries
//! (`summary.json`), as DESIGN.md describes them.
//!
//! A run pushes one [`FrameRow`] per frame into a [`MetricsCsv`], events into an [`EventLog`],
//! and at the end builds a [`RunSummary`] from all rows.

use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};

use serde::Serialize;

/// Errors of writing metrics files.
#[derive(Debug, thiserror::Error)]
pub enum MetricsError {
    /// A file could not be created or written.
    #[error("{}: {source}", path.display())]
    Io {
        /// The file.
        path: PathBuf,
        /// The I/O error.
        source: std::io::Error,
    },
    /// A metrics file read back does not hold what [`MetricsCsv`] writes.
    #[error("{}: line {line}: {what}", path.display())]
    Parse {
        /// The file.
        path: PathBuf,
        /// The line, from 1.
        line: usize,
        /// What is wrong.
        what: String,
    },
    /// A value could not be encoded as JSON.
    #[error("{}: {source}", path.display())]
    Json {
        /// The file.
        path: PathBuf,
        /// The encoding error.
        source: serde_json::Error,
    },
}

/// Number of patches in each lifecycle state (DESIGN.md: stage, settle, fade in, step, rest,
/// revert).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize)]
pub struct PatchCounts {
    /// Converted, its chunks being uploaded within the byte budget.
    pub staging: u32,
    /// Settling hidden after upload.
    pub settling: u32,
    /// Fading in over the terrain.
    pub fading: u32,
    /// Stepped every frame.
    pub active: u32,
    /// At rest: not stepped, still drawn.
    pub resting: u32,
    /// Being converted back into the heightfield.
    pub reverting: u32,
}

impl PatchCounts {
    /// Live patches (every state).
    pub fn live(&self) -> u32 {
        self.staging + self.settling + self.fading + self.active + self.resting + self.reverting
    }
}

/// One frame of a run: one row of `metrics.csv`.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize)]
pub struct FrameRow {
    /// Frame index from 0.
    pub frame: u64,
    /// Simulated time at the end of the frame, seconds.
    pub sim_time_s: f64,
    /// Wall time of the whole frame, milliseconds.
    pub frame_ms: f64,
    /// Wall time of the update (terrain edits, clipmap update, simulation steps), milliseconds.
    pub update_ms: f64,
    /// Wall time of rendering (including read-back of a written frame), milliseconds.
    pub render_ms: f64,
    /// Wall time spent converting between heightfield and particles, milliseconds.
    pub convert_ms: f64,
    /// Bytes uploaded to the GPU this frame.
    pub upload_bytes: u64,
    /// Patches by state.
    pub patches: PatchCounts,
    /// Particles being simulated.
    pub particles_active: u64,
    /// Particles drawn.
    pub particles_drawn: u64,
    /// Dynamic objects in the world (on the heightfield or in a patch).
    pub objects: u64,
    /// Bytes the pooled simulations hold at capacity (host memory on the CPU backend, GPU
    /// memory on the GPU backend).
    pub sim_bytes: u64,
    /// Resident set size of the process, bytes (0 where unknown).
    pub rss_bytes: u64,
    /// GPU memory allocated by the renderer and, on the GPU backend, the simulations, bytes.
    pub gpu_bytes: u64,
    /// Terrain triangles drawn (0 without rendering).
    pub triangles: u64,
    /// Wall time from this frame's start to the next frame's, milliseconds: the frame's work
    /// and, in a paced run, its wait for the next 20 ms tick (the interval a display paced
    /// to the frames shows it for; about `frame_ms` in an unpaced run).
    pub interval_ms: f64,
    /// Frames the drawn patches owe at the end of the frame under a step budget
    /// (`StepBudget`; 0 without one).
    pub patch_frames_owed: u64,
    /// Frames due that the drawn patches skipped in this frame under a step budget (their
    /// clocks fell behind the world's; 0 without one).
    pub patch_frames_skipped: u64,
    /// Frames the patches stepped in this frame (drawn and hidden), over all patches.
    pub patch_frames_stepped: u64,
    /// Contacts of this frame's substeps that found no free contact-history slot (they acted
    /// without stored shear and rolling), over all patches stepped in the frame loop.
    pub history_overflow: u64,
    /// The most contact passes one patch frame took in this frame (the DEM: a pass a substep;
    /// the position-based model: its iterations and velocity pass a substep), 0 when no patch
    /// stepped.
    pub contact_passes: u32,
    /// Bytes the process holds allocated on its heap at the end of the frame
    /// ([`heap_bytes`]; 0 where the [`CountingAllocator`] is not installed).
    pub heap_bytes: u64,
}

impl FrameRow {
    /// Whether a conversion runs in this frame: a patch is staging, settling or reverting, or
    /// conversion time was spent (`convert_ms > 0`, e.g. an object's particle shell).
    pub fn is_conversion(&self) -> bool {
        self.convert_ms > 0.0
            || self.patches.staging > 0
            || self.patches.settling > 0
            || self.patches.reverting > 0
    }
}

/// The columns of `metrics.csv`, in order.
pub const CSV_COLUMNS: [&str; 27] = [
    "frame",
    "sim_time_s",
    "frame_ms",
    "update_ms",
    "render_ms",
    "convert_ms",
    "upload_bytes",
    "patches_staging",
    "patches_settling",
    "patches_fading",
    "patches_active",
    "patches_resting",
    "patches_reverting",
    "particles_active",
    "particles_drawn",
    "objects",
    "sim_bytes",
    "rss_bytes",
    "gpu_bytes",
    "triangles",
    "interval_ms",
    "patch_frames_owed",
    "patch_frames_skipped",
    "patch_frames_stepped",
    "history_overflow",
    "contact_passes",
    "heap_bytes",
];

/// Writer of `metrics.csv`: a header line, then one line per frame.
pub struct MetricsCsv {
    path: PathBuf,
    out: BufWriter<File>,
}

impl MetricsCsv {
    /// Creates (or truncates) the file and writes the header.
    pub fn create(path: &Path) -> Result<Self, MetricsError> {
        let io = |source| MetricsError::Io {
            path: path.to_path_buf(),
            source,
        };
        let mut out = BufWriter::new(File::create(path).map_err(io)?);
        writeln!(out, "{}", CSV_COLUMNS.join(",")).map_err(io)?;
        Ok(Self {
            path: path.to_path_buf(),
            out,
        })
    }

    /// Appends one frame.
    pub fn write_row(&mut self, r: &FrameRow) -> Result<(), MetricsError> {
        let p = &r.patches;
        writeln!(
            self.out,
            "{},{:.4},{:.4},{:.4},{:.4},{:.4},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{:.4},{},{},{},{},{},{}",
            r.frame,
            r.sim_time_s,
            r.frame_ms,
            r.update_ms,
            r.render_ms,
            r.convert_ms,
            r.upload_bytes,
            p.staging,
            p.settling,
            p.fading,
            p.active,
            p.resting,
            p.reverting,
            r.particles_active,
            r.particles_drawn,
            r.objects,
            r.sim_bytes,
            r.rss_bytes,
            r.gpu_bytes,
            r.triangles,
            r.interval_ms,
            r.patch_frames_owed,
            r.patch_frames_skipped,
            r.patch_frames_stepped,
            r.history_overflow,
            r.contact_passes,
            r.heap_bytes
        )
        .map_err(|source| MetricsError::Io {
            path: self.path.clone(),
            source,
        })
    }

    /// Writes what is buffered to the file, keeping it open.
    pub fn flush(&mut self) -> Result<(), MetricsError> {
        self.out.flush().map_err(|source| MetricsError::Io {
            path: self.path.clone(),
            source,
        })
    }

    /// Reads the rows written so far back from the file (after [`MetricsCsv::flush`]), so a
    /// long run need not keep them in memory.
    pub fn read_back(&mut self) -> Result<Vec<FrameRow>, MetricsError> {
        self.flush()?;
        read_rows(&self.path)
    }

    /// Flushes what is buffered.
    pub fn finish(mut self) -> Result<(), MetricsError> {
        self.flush()
    }
}

/// Reads a `metrics.csv` written by [`MetricsCsv`] (its columns found by the header's names).
pub fn read_rows(path: &Path) -> Result<Vec<FrameRow>, MetricsError> {
    let bad = |line: usize, what: String| MetricsError::Parse {
        path: path.to_path_buf(),
        line,
        what,
    };
    let text = std::fs::read_to_string(path).map_err(|source| MetricsError::Io {
        path: path.to_path_buf(),
        source,
    })?;
    let mut lines = text.lines();
    let header: Vec<&str> = lines.next().unwrap_or_default().split(',').collect();
    let mut index = [0usize; CSV_COLUMNS.len()];
    for (slot, name) in index.iter_mut().zip(CSV_COLUMNS) {
        *slot = header
            .iter()
            .position(|h| *h == name)
            .ok_or_else(|| bad(1, format!("no column {name}")))?;
    }
    let mut rows = Vec::new();
    for (n, line) in lines.enumerate() {
        let cells: Vec<&str> = line.split(',').collect();
        let mut v = [0f64; CSV_COLUMNS.len()];
        for (k, (&i, name)) in index.iter().zip(CSV_COLUMNS).enumerate() {
            v[k] = cells
                .get(i)
                .and_then(|c| c.parse::<f64>().ok())
                .ok_or_else(|| bad(n + 2, format!("{name} is not a number")))?;
        }
        // Counts are written as integers; `as` takes them back exactly.
        let u = |k: usize| v[k] as u64;
        let c = |k: usize| v[k] as u32;
        rows.push(FrameRow {
            frame: u(0),
            sim_time_s: v[1],
            frame_ms: v[2],
            update_ms: v[3],
            render_ms: v[4],
            convert_ms: v[5],
            upload_bytes: u(6),
            patches: PatchCounts {
                staging: c(7),
                settling: c(8),
                fading: c(9),
                active: c(10),
                resting: c(11),
                reverting: c(12),
            },
            particles_active: u(13),
            particles_drawn: u(14),
            objects: u(15),
            sim_bytes: u(16),
            rss_bytes: u(17),
            gpu_bytes: u(18),
            triangles: u(19),
            interval_ms: v[20],
            patch_frames_owed: u(21),
            patch_frames_skipped: u(22),
            patch_frames_stepped: u(23),
            history_overflow: u(24),
            contact_passes: c(25),
            heap_bytes: u(26),
        });
    }
    Ok(rows)
}

/// One line of `events.jsonl`: a patch lifecycle step or a fault.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Event {
    /// Simulated time, seconds.
    pub time_s: f64,
    /// The patch the event concerns (none for run-wide events).
    pub patch: Option<u64>,
    /// What happened, e.g. `run_started`, `patch_at_rest`, `sim_blew_up`.
    pub kind: String,
    /// Further fields of the event, merged into the line's object.
    #[serde(flatten)]
    pub fields: serde_json::Map<String, serde_json::Value>,
}

impl Event {
    /// An event with no further fields.
    pub fn new(time_s: f64, patch: Option<u64>, kind: impl Into<String>) -> Self {
        Self {
            time_s,
            patch,
            kind: kind.into(),
            fields: Default::default(),
        }
    }

    /// Adds a field (a value that does not encode as JSON is stored as null).
    pub fn with(mut self, key: &str, value: impl Serialize) -> Self {
        self.fields.insert(
            key.to_owned(),
            serde_json::to_value(value).unwrap_or(serde_json::Value::Null),
        );
        self
    }
}

/// Writer of `events.jsonl`: one JSON object per line.
pub struct EventLog {
    path: PathBuf,
    out: BufWriter<File>,
    count: u64,
}

impl EventLog {
    /// Creates (or truncates) the file.
    pub fn create(path: &Path) -> Result<Self, MetricsError> {
        let out = File::create(path).map_err(|source| MetricsError::Io {
            path: path.to_path_buf(),
            source,
        })?;
        Ok(Self {
            path: path.to_path_buf(),
            out: BufWriter::new(out),
            count: 0,
        })
    }

    /// Appends one event.
    pub fn log(&mut self, e: &Event) -> Result<(), MetricsError> {
        serde_json::to_writer(&mut self.out, e).map_err(|source| MetricsError::Json {
            path: self.path.clone(),
            source,
        })?;
        self.out
            .write_all(b"\n")
            .map_err(|source| MetricsError::Io {
                path: self.path.clone(),
                source,
            })?;
        self.count += 1;
        Ok(())
    }

    /// Events written so far.
    pub fn count(&self) -> u64 {
        self.count
    }

    /// Writes what is buffered to the file (a run calls it after each frame's events, so the
    /// file holds every event so far even if the process is killed).
    pub fn flush(&mut self) -> Result<(), MetricsError> {
        self.out.flush().map_err(|source| MetricsError::Io {
            path: self.path.clone(),
            source,
        })
    }

    /// Flushes what is buffered.
    pub fn finish(mut self) -> Result<(), MetricsError> {
        self.out.flush().map_err(|source| MetricsError::Io {
            path: self.path.clone(),
            source,
        })
    }
}

/// Order statistics of a series of milliseconds.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize)]
pub struct MsStats {
    /// Arithmetic mean.
    pub mean: f64,
    /// Median (the 50th percentile).
    pub median: f64,
    /// 95th percentile.
    pub p95: f64,
    /// 99th percentile.
    pub p99: f64,
    /// Largest value.
    pub max: f64,
}

/// The `q`-quantile (0..=1) of sorted values, nearest rank; 0 for no values.
pub fn quantile(sorted: &[f64], q: f64) -> f64 {
    if sorted.is_empty() {
        return 0.0;
    }
    let rank = (q.clamp(0.0, 1.0) * sorted.len() as f64).ceil() as usize;
    sorted[rank.clamp(1, sorted.len()) - 1]
}

impl MsStats {
    /// Statistics of `values` (NaN values are ignored).
    pub fn of(values: impl IntoIterator<Item = f64>) -> Self {
        let mut v: Vec<f64> = values.into_iter().filter(|x| !x.is_nan()).collect();
        if v.is_empty() {
            return Self::default();
        }
        v.sort_by(f64::total_cmp);
        Self {
            mean: v.iter().sum::<f64>() / v.len() as f64,
            median: quantile(&v, 0.5),
            p95: quantile(&v, 0.95),
            p99: quantile(&v, 0.99),
            max: *v.last().unwrap(),
        }
    }
}

/// Frames before a conversion episode whose median is its local baseline (see
/// [`StutterEpisode`]).
pub const LOCAL_BASELINE_FRAMES: usize = 50;

/// One conversion episode: a run of consecutive frames in which a conversion runs
/// ([`FrameRow::is_conversion`]), measured against the frames just before it.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct StutterEpisode {
    /// Index of its first frame.
    pub first_frame: u64,
    /// Frames it lasted.
    pub frames: u64,
    /// Index of its slowest frame.
    pub worst_frame: u64,
    /// Wall time of its slowest frame, milliseconds.
    pub worst_frame_ms: f64,
    /// Median wall time of the last [`LOCAL_BASELINE_FRAMES`] frames without a conversion
    /// before it (fewer at the start of a run), milliseconds; none when there are none.
    pub baseline_median_ms: Option<f64>,
    /// Frames in that baseline.
    pub baseline_frames: u64,
    /// `worst_frame_ms / baseline_median_ms`: the episode's local stutter ratio.
    pub local_ratio: Option<f64>,
}

/// The conversion episodes of a run, in order (see [`StutterEpisode`]).
pub fn stutter_episodes(rows: &[FrameRow]) -> Vec<StutterEpisode> {
    let mut out = Vec::new();
    let mut k = 0;
    while k < rows.len() {
        if !rows[k].is_conversion() {
            k += 1;
            continue;
        }
        let start = k;
        while k < rows.len() && rows[k].is_conversion() {
            k += 1;
        }
        let (worst, worst_ms) = rows[start..k].iter().map(|r| (r.frame, r.frame_ms)).fold(
            (rows[start].frame, f64::NEG_INFINITY),
            |a, b| {
                if b.1 > a.1 { b } else { a }
            },
        );
        let mut base: Vec<f64> = rows[..start]
            .iter()
            .rev()
            .filter(|r| !r.is_conversion() && !r.frame_ms.is_nan())
            .take(LOCAL_BASELINE_FRAMES)
            .map(|r| r.frame_ms)
            .collect();
        base.sort_by(f64::total_cmp);
        let baseline = (!base.is_empty()).then(|| quantile(&base, 0.5));
        out.push(StutterEpisode {
            first_frame: rows[start].frame,
            frames: (k - start) as u64,
            worst_frame: worst,
            worst_frame_ms: worst_ms,
            baseline_median_ms: baseline,
            baseline_frames: base.len() as u64,
            local_ratio: baseline.filter(|&b| b > 0.0).map(|b| worst_ms / b),
        });
    }
    out
}

/// `summary.json`: totals and statistics of a whole run.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct RunSummary {
    /// Scene name.
    pub scene: String,
    /// `cpu` or `gpu`: the backend that ran the simulation (`none` when nothing was simulated).
    pub backend: String,
    /// Adapter name (none when no adapter was used).
    pub adapter: Option<String>,
    /// Whether frames were rendered.
    pub rendered: bool,
    /// Frames run.
    pub frames: u64,
    /// Simulated time, seconds.
    pub sim_time_s: f64,
    /// Wall time of the whole run, seconds.
    pub wall_time_s: f64,
    /// Frame times.
    pub frame_ms: MsStats,
    /// Update times.
    pub update_ms: MsStats,
    /// Render times.
    pub render_ms: MsStats,
    /// Conversion times (heightfield to granules and back, shells) of the frames with one.
    pub convert_ms: MsStats,
    /// Frame times of the frames in which a conversion ran ([`FrameRow::is_conversion`]).
    pub frame_ms_converting: MsStats,
    /// Mean frames per second over the run (1000 / mean frame ms).
    pub mean_fps: f64,
    /// Frames per second of the median frame (1000 / median frame ms).
    pub median_fps: f64,
    /// Worst frame during a conversion (a patch staging, settling or reverting, or
    /// conversion time spent) over the median frame of the whole run (the paper's downward
    /// spike after a particle insertion, as a ratio; issue 6's target 1.25 or less); none
    /// when no conversion happened.
    pub stutter_ratio: Option<f64>,
    /// The worst local ratio of the conversion episodes: an episode's worst frame over the
    /// median of the [`LOCAL_BASELINE_FRAMES`] conversion-free frames before it (so a
    /// conversion early in a run, before the patches are busy, is measured against its own
    /// surroundings); none without an episode that has a baseline.
    pub stutter_ratio_local: Option<f64>,
    /// The conversion's own share: the most conversion work one frame did on the frame loop
    /// (`convert_ms`: to granules, settling, the depth image, the splice, shells; work on
    /// worker threads is not in it) added to the median frame, over the median frame. Where
    /// conversions run off the frame, `stutter_ratio` measures the stepping of the other
    /// patches in the frames a conversion overlaps; this measures what the conversion adds to
    /// a frame. None without conversion work.
    pub conversion_cost_ratio: Option<f64>,
    /// Frame times of the frames that stepped a patch (`patch_frames_stepped` above 0): the
    /// frames that do the simulation's work.
    pub frame_ms_stepping: MsStats,
    /// The work ratio: the worst frame during a conversion over the median frame that
    /// stepped a patch. Idle frames (nothing to step) do not lower the median it divides by,
    /// as they do `stutter_ratio`'s. None without a conversion or without a stepping frame.
    pub work_ratio: Option<f64>,
    /// Frame intervals (`FrameRow::interval_ms`: start to start, the pacing wait included).
    pub interval_ms: MsStats,
    /// The stutter ratio of the intervals: the longest interval of a frame during a
    /// conversion over the median interval. In a run paced to 20 ms frames it is what the
    /// paced display shows (a frame whose work fits in its 20 ms is shown for 20 ms, one that
    /// overruns for longer); in an unpaced run it follows `stutter_ratio`. None when no
    /// conversion happened.
    pub stutter_ratio_paced: Option<f64>,
    /// Patch frames stepped over the run, over all patches (hidden and drawn).
    pub patch_frames_stepped: u64,
    /// Patch frames skipped under a step budget over the run: simulated time the drawn
    /// patches lost against the world's (0 without a budget).
    pub patch_frames_skipped: u64,
    /// Contacts that found no free history slot over the run (metrics.csv's
    /// `history_overflow` summed).
    pub history_overflow: u64,
    /// Median of metrics.csv's `contact_passes` over the frames in which a patch stepped
    /// (0 when none did).
    pub contact_passes_median: u32,
    /// The most contact passes a patch frame took in the run.
    pub contact_passes_max: u32,
    /// Frames in which a conversion ran.
    pub conversion_frames: u64,
    /// The conversion episodes (runs of consecutive conversion frames), each with its local
    /// ratio.
    pub conversion_episodes: Vec<StutterEpisode>,
    /// The `--shrink` the run used (1 = full size; none for runs without patches).
    pub shrink: Option<f32>,
    /// The compositing of rendered world runs (`paper` or `masked`).
    pub compositing: Option<String>,
    /// Bytes uploaded to the GPU in total.
    pub upload_bytes_total: u64,
    /// Largest number of simulated particles in a frame.
    pub particles_peak: u64,
    /// Largest number of particles drawn in a frame.
    pub particles_drawn_peak: u64,
    /// Largest number of live patches in a frame.
    pub patches_peak: u32,
    /// Objects at the end of the run.
    pub objects: u64,
    /// Largest memory of the pooled simulations, bytes.
    pub sim_peak_bytes: u64,
    /// Largest resident set size seen, bytes.
    pub rss_peak_bytes: u64,
    /// Largest GPU memory seen, bytes.
    pub gpu_peak_bytes: u64,
    /// Events logged.
    pub events: u64,
    /// Output files written, relative to the output folder.
    pub files: Vec<String>,
    /// Whether the run was stopped early by SIGINT or SIGTERM (its files hold the frames run
    /// until then).
    pub interrupted: bool,
}

impl RunSummary {
    /// Builds the statistics from the frame rows; the caller fills in the rest.
    pub fn from_rows(rows: &[FrameRow]) -> Self {
        let frame_ms = MsStats::of(rows.iter().map(|r| r.frame_ms));
        let converting: Vec<&FrameRow> = rows.iter().filter(|r| r.is_conversion()).collect();
        let stutter_ratio = if converting.is_empty() || frame_ms.median <= 0.0 {
            None
        } else {
            let worst = converting.iter().map(|r| r.frame_ms).fold(0.0, f64::max);
            Some(worst / frame_ms.median)
        };
        let frame_ms_stepping = MsStats::of(
            rows.iter()
                .filter(|r| r.patch_frames_stepped > 0)
                .map(|r| r.frame_ms),
        );
        let work_ratio = (!converting.is_empty() && frame_ms_stepping.median > 0.0).then(|| {
            let worst = converting.iter().map(|r| r.frame_ms).fold(0.0, f64::max);
            worst / frame_ms_stepping.median
        });
        let worst_work = rows.iter().map(|r| r.convert_ms).fold(0.0, f64::max);
        let conversion_cost_ratio = (worst_work > 0.0 && frame_ms.median > 0.0)
            .then(|| (frame_ms.median + worst_work) / frame_ms.median);
        let interval_ms = MsStats::of(rows.iter().map(|r| r.interval_ms));
        let stutter_ratio_paced = (!converting.is_empty() && interval_ms.median > 0.0).then(|| {
            let worst = converting.iter().map(|r| r.interval_ms).fold(0.0, f64::max);
            worst / interval_ms.median
        });
        let episodes = stutter_episodes(rows);
        let stutter_ratio_local = episodes
            .iter()
            .filter_map(|e| e.local_ratio)
            .fold(None, |a: Option<f64>, r| Some(a.map_or(r, |a| a.max(r))));
        Self {
            scene: String::new(),
            backend: String::new(),
            adapter: None,
            rendered: false,
            frames: rows.len() as u64,
            sim_time_s: rows.last().map_or(0.0, |r| r.sim_time_s),
            wall_time_s: 0.0,
            frame_ms,
            update_ms: MsStats::of(rows.iter().map(|r| r.update_ms)),
            render_ms: MsStats::of(rows.iter().map(|r| r.render_ms)),
            convert_ms: MsStats::of(
                rows.iter()
                    .filter(|r| r.convert_ms > 0.0)
                    .map(|r| r.convert_ms),
            ),
            frame_ms_converting: MsStats::of(converting.iter().map(|r| r.frame_ms)),
            mean_fps: if frame_ms.mean > 0.0 {
                1000.0 / frame_ms.mean
            } else {
                0.0
            },
            median_fps: if frame_ms.median > 0.0 {
                1000.0 / frame_ms.median
            } else {
                0.0
            },
            stutter_ratio,
            stutter_ratio_local,
            conversion_cost_ratio,
            frame_ms_stepping,
            work_ratio,
            interval_ms,
            stutter_ratio_paced,
            patch_frames_stepped: rows.iter().map(|r| r.patch_frames_stepped).sum(),
            patch_frames_skipped: rows.iter().map(|r| r.patch_frames_skipped).sum(),
            history_overflow: rows.iter().map(|r| r.history_overflow).sum(),
            contact_passes_median: {
                let mut p: Vec<u32> = rows
                    .iter()
                    .map(|r| r.contact_passes)
                    .filter(|&p| p > 0)
                    .collect();
                p.sort_unstable();
                p.get(p.len() / 2).copied().unwrap_or(0)
            },
            contact_passes_max: rows.iter().map(|r| r.contact_passes).max().unwrap_or(0),
            conversion_frames: converting.len() as u64,
            conversion_episodes: episodes,
            shrink: None,
            compositing: None,
            upload_bytes_total: rows.iter().map(|r| r.upload_bytes).sum(),
            particles_peak: rows.iter().map(|r| r.particles_active).max().unwrap_or(0),
            particles_drawn_peak: rows.iter().map(|r| r.particles_drawn).max().unwrap_or(0),
            patches_peak: rows.iter().map(|r| r.patches.live()).max().unwrap_or(0),
            objects: rows.last().map_or(0, |r| r.objects),
            sim_peak_bytes: rows.iter().map(|r| r.sim_bytes).max().unwrap_or(0),
            rss_peak_bytes: rows.iter().map(|r| r.rss_bytes).max().unwrap_or(0),
            gpu_peak_bytes: rows.iter().map(|r| r.gpu_bytes).max().unwrap_or(0),
            events: 0,
            files: Vec::new(),
            interrupted: false,
        }
    }

    /// Writes the summary as pretty JSON.
    pub fn write(&self, path: &Path) -> Result<(), MetricsError> {
        let text = serde_json::to_string_pretty(self).map_err(|source| MetricsError::Json {
            path: path.to_path_buf(),
            source,
        })?;
        std::fs::write(path, text + "\n").map_err(|source| MetricsError::Io {
            path: path.to_path_buf(),
            source,
        })
    }
}

/// The system allocator, counting the bytes it holds allocated. A binary installs it with
/// `#[global_allocator]`; [`heap_bytes`] then reads the count. Unlike the resident set, the
/// count does not include pages the allocator keeps after a free, so it tells growth of the
/// program's data from the allocator's fragmentation.
pub struct CountingAllocator;

static HEAP_BYTES: std::sync::atomic::AtomicU64 = std::sync::atomic::AtomicU64::new(0);

/// Adds `delta` bytes (wrapping: a negative change as its two's complement) to the count where
/// the allocator's call gave a block; returns the block.
#[inline]
fn counted(block: *mut u8, delta: u64) -> *mut u8 {
    if !block.is_null() {
        HEAP_BYTES.fetch_add(delta, std::sync::atomic::Ordering::Relaxed);
    }
    block
}

#[allow(unsafe_code)]
// SAFETY: every call is passed to `System` unchanged; the count is an atomic updated after
// the call succeeds, with the layout's size (what the caller frees with).
unsafe impl std::alloc::GlobalAlloc for CountingAllocator {
    unsafe fn alloc(&self, layout: std::alloc::Layout) -> *mut u8 {
        // SAFETY: the caller's contract for `alloc` is `System`'s.
        counted(
            unsafe { std::alloc::System.alloc(layout) },
            layout.size() as u64,
        )
    }

    unsafe fn alloc_zeroed(&self, layout: std::alloc::Layout) -> *mut u8 {
        // SAFETY: as `alloc`.
        counted(
            unsafe { std::alloc::System.alloc_zeroed(layout) },
            layout.size() as u64,
        )
    }

    unsafe fn dealloc(&self, ptr: *mut u8, layout: std::alloc::Layout) {
        // SAFETY: `ptr` came from this allocator, that is from `System`, with `layout`.
        unsafe { std::alloc::System.dealloc(ptr, layout) };
        HEAP_BYTES.fetch_sub(layout.size() as u64, std::sync::atomic::Ordering::Relaxed);
    }

    unsafe fn realloc(&self, ptr: *mut u8, layout: std::alloc::Layout, new_size: usize) -> *mut u8 {
        let delta = (new_size as u64).wrapping_sub(layout.size() as u64);
        // SAFETY: `ptr` came from `System` with `layout`; the caller's contract is `System`'s.
        counted(
            unsafe { std::alloc::System.realloc(ptr, layout, new_size) },
            delta,
        )
    }
}

/// Bytes allocated and not yet freed through the [`CountingAllocator`]; 0 where it is not the
/// global allocator (nothing is counted then).
pub fn heap_bytes() -> u64 {
    HEAP_BYTES.load(std::sync::atomic::Ordering::Relaxed)
}

/// Resident set size of this process in bytes, from `/proc/self/status` (`VmRSS`); 0 where
/// that is not available.
pub fn rss_bytes() -> u64 {
    proc_status_kib("VmRSS:").map_or(0, |k| k * 1024)
}

/// Peak resident set size of this process in bytes (`VmHWM`); 0 where not available.
pub fn peak_rss_bytes() -> u64 {
    proc_status_kib("VmHWM:").map_or(0, |k| k * 1024)
}

/// Physical memory of the machine in bytes, from `/proc/meminfo` (`MemTotal`); `None` where
/// that is not available.
pub fn host_memory_bytes() -> Option<u64> {
    let info = std::fs::read_to_string("/proc/meminfo").ok()?;
    parse_status_kib(&info, "MemTotal:").map(|k| k * 1024)
}

fn proc_status_kib(key: &str) -> Option<u64> {
    let status = std::fs::read_to_string("/proc/self/status").ok()?;
    parse_status_kib(&status, key)
}

fn parse_status_kib(status: &str, key: &str) -> Option<u64> {
    status
        .lines()
        .find_map(|l| l.strip_prefix(key))
        .and_then(|rest| rest.split_whitespace().next())
        .and_then(|n| n.parse().ok())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn quantiles_nearest_rank() {
        let v: Vec<f64> = (1..=100).map(f64::from).collect();
        assert_eq!(quantile(&v, 0.5), 50.0);
        assert_eq!(quantile(&v, 0.95), 95.0);
        assert_eq!(quantile(&v, 0.99), 99.0);
        assert_eq!(quantile(&v, 1.0), 100.0);
        assert_eq!(quantile(&[7.0], 0.5), 7.0);
    }

    #[test]
    fn stutter_ratio_only_with_conversions() {
        let mut rows: Vec<FrameRow> = (0..10)
            .map(|i| FrameRow {
                frame: i,
                frame_ms: 10.0,
                ..Default::default()
            })
            .collect();
        assert_eq!(RunSummary::from_rows(&rows).stutter_ratio, None);
        assert_eq!(RunSummary::from_rows(&rows).conversion_cost_ratio, None);
        rows[3].frame_ms = 40.0;
        rows[3].convert_ms = 25.0;
        rows[7].frame_ms = 80.0; // the worst frame, but not during a conversion
        let s = RunSummary::from_rows(&rows);
        assert_eq!(s.stutter_ratio, Some(4.0));
        // The conversion's own 25 ms on a median frame of 10 ms.
        assert_eq!(s.conversion_cost_ratio, Some(3.5));
        assert_eq!(s.conversion_frames, 1);
        assert_eq!(s.frame_ms.max, 80.0);
        assert_eq!(s.frame_ms.median, 10.0);
        assert_eq!(s.frame_ms_converting.max, 40.0);
        assert_eq!(s.convert_ms.max, 25.0);
        assert_eq!(s.median_fps, 100.0);
    }

    #[test]
    fn the_paced_ratio_takes_the_intervals() {
        // Paced to 20 ms: work of 2 ms idle and 15 ms stepping is shown for 20 ms each; a
        // conversion frame whose work overran to 26 ms is shown for 26 ms.
        let mut rows: Vec<FrameRow> = (0..20)
            .map(|i| FrameRow {
                frame: i,
                frame_ms: if i % 2 == 0 { 2.0 } else { 15.0 },
                interval_ms: 20.0,
                patch_frames_stepped: 1,
                patch_frames_skipped: u64::from(i % 2 == 1),
                ..Default::default()
            })
            .collect();
        rows[5].patches.staging = 1;
        rows[5].frame_ms = 26.0;
        rows[5].interval_ms = 26.0;
        let s = RunSummary::from_rows(&rows);
        assert_eq!(s.interval_ms.median, 20.0);
        assert_eq!(s.stutter_ratio_paced, Some(1.3));
        // The work's ratio takes the median of the work (nearest rank: an idle frame's).
        assert_eq!(s.frame_ms.median, 2.0);
        assert_eq!(s.stutter_ratio, Some(13.0));
        // Every frame stepped a patch here, so the work ratio divides by the same median.
        assert_eq!(s.work_ratio, Some(13.0));
        assert_eq!((s.patch_frames_stepped, s.patch_frames_skipped), (20, 10));
        rows[5].patches.staging = 0;
        assert_eq!(RunSummary::from_rows(&rows).stutter_ratio_paced, None);
    }

    #[test]
    fn the_work_ratio_divides_by_the_frames_that_step_a_patch() {
        // 80 idle frames of 0.5 ms and 20 frames of 12 ms that step a patch; a conversion
        // frame of 15 ms among the stepping ones.
        let mut rows: Vec<FrameRow> = (0..100)
            .map(|i| FrameRow {
                frame: i,
                frame_ms: if i < 80 { 0.5 } else { 12.0 },
                patch_frames_stepped: u64::from(i >= 80),
                ..Default::default()
            })
            .collect();
        assert_eq!(RunSummary::from_rows(&rows).work_ratio, None);
        rows[90].patches.settling = 1;
        rows[90].frame_ms = 15.0;
        let s = RunSummary::from_rows(&rows);
        assert_eq!(s.frame_ms_stepping.median, 12.0);
        assert_eq!(s.work_ratio, Some(1.25));
        // Over every frame the same conversion reads 30 times the median (an idle frame).
        assert_eq!(s.stutter_ratio, Some(30.0));
        // No frame steps a patch: no work ratio.
        for r in &mut rows {
            r.patch_frames_stepped = 0;
        }
        assert_eq!(RunSummary::from_rows(&rows).work_ratio, None);
    }

    #[test]
    fn settling_staging_and_reverting_frames_are_conversion_frames() {
        let mut rows: Vec<FrameRow> = (0..20)
            .map(|i| FrameRow {
                frame: i,
                frame_ms: 10.0,
                ..Default::default()
            })
            .collect();
        // A settle with no conversion time of its own, then a revert frame.
        rows[4].patches.staging = 1;
        rows[4].frame_ms = 11.0;
        rows[5].patches.settling = 1;
        rows[5].frame_ms = 30.0;
        rows[6].patches.settling = 1;
        rows[12].patches.reverting = 1;
        rows[12].frame_ms = 15.0;
        rows[15].frame_ms = 90.0; // not a conversion frame
        let s = RunSummary::from_rows(&rows);
        assert_eq!(s.conversion_frames, 4);
        assert_eq!(s.frame_ms.median, 10.0);
        assert_eq!(s.stutter_ratio, Some(3.0));
        assert_eq!(s.frame_ms_converting.max, 30.0);
        // convert_ms statistics stay over the frames that spent conversion time (none here).
        assert_eq!(s.convert_ms.max, 0.0);
        assert_eq!(s.conversion_episodes.len(), 2);
        let e = &s.conversion_episodes[0];
        assert_eq!((e.first_frame, e.frames, e.worst_frame), (4, 3, 5));
        assert_eq!(e.baseline_frames, 4);
        assert_eq!(e.local_ratio, Some(3.0));
        let e = &s.conversion_episodes[1];
        assert_eq!((e.first_frame, e.frames, e.worst_frame), (12, 1, 12));
        assert_eq!(e.baseline_frames, 9);
        assert_eq!(e.local_ratio, Some(1.5));
        assert_eq!(s.stutter_ratio_local, Some(3.0));
    }

    #[test]
    fn local_ratio_uses_the_frames_just_before_the_episode() {
        // 100 fast frames, then 100 slow ones (patches busy), then a conversion: the run's
        // median is the fast frames', the local baseline the slow ones'.
        let mut rows: Vec<FrameRow> = (0..201)
            .map(|i| FrameRow {
                frame: i,
                frame_ms: if i < 100 { 5.0 } else { 20.0 },
                ..Default::default()
            })
            .collect();
        rows[200].convert_ms = 1.0;
        rows[200].frame_ms = 24.0;
        // The episode's own frames are not in a later baseline: a conversion frame at 150
        // would be skipped.
        rows[150].patches.settling = 1;
        rows[150].frame_ms = 1000.0;
        let eps = stutter_episodes(&rows);
        assert_eq!(eps.len(), 2);
        let last = eps[1];
        assert_eq!(last.baseline_frames, LOCAL_BASELINE_FRAMES as u64);
        assert_eq!(last.baseline_median_ms, Some(20.0));
        assert!((last.local_ratio.unwrap() - 1.2).abs() < 1e-12);
        // The first episode's baseline: 50 frames before frame 150, all slow.
        assert_eq!(eps[0].baseline_median_ms, Some(20.0));
        // No baseline for an episode in the first frame.
        let mut rows2 = rows.clone();
        rows2[0].convert_ms = 2.0;
        assert_eq!(stutter_episodes(&rows2)[0].local_ratio, None);
        assert_eq!(stutter_episodes(&rows2)[0].baseline_frames, 0);
        let s = RunSummary::from_rows(&rows);
        assert_eq!(s.stutter_ratio_local, Some(50.0));
    }

    #[test]
    fn csv_rows_have_one_value_per_column() {
        let dir = std::env::temp_dir().join(format!("granterra-metrics-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("metrics.csv");
        let mut csv = MetricsCsv::create(&path).unwrap();
        let row = FrameRow {
            frame: 3,
            patches: PatchCounts {
                staging: 1,
                resting: 2,
                ..Default::default()
            },
            objects: 4,
            sim_bytes: 5,
            ..Default::default()
        };
        csv.write_row(&row).unwrap();
        csv.finish().unwrap();
        let text = std::fs::read_to_string(&path).unwrap();
        let lines: Vec<&str> = text.lines().collect();
        assert_eq!(lines[0], CSV_COLUMNS.join(","));
        let values: Vec<&str> = lines[1].split(',').collect();
        assert_eq!(values.len(), CSV_COLUMNS.len());
        let col = |name: &str| values[CSV_COLUMNS.iter().position(|c| *c == name).unwrap()];
        assert_eq!(col("frame"), "3");
        assert_eq!(col("patches_staging"), "1");
        assert_eq!(col("patches_resting"), "2");
        assert_eq!(col("objects"), "4");
        assert_eq!(col("sim_bytes"), "5");
        assert_eq!(row.patches.live(), 3);
        std::fs::remove_dir_all(&dir).ok();
    }

    #[test]
    fn rows_read_back_as_written() {
        let dir = std::env::temp_dir().join(format!("granterra-readback-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("metrics.csv");
        let mut csv = MetricsCsv::create(&path).unwrap();
        // Every field distinct; times at the file's four decimals.
        let rows: Vec<FrameRow> = (0..3u64)
            .map(|i| FrameRow {
                frame: i,
                sim_time_s: 0.02 * (i + 1) as f64,
                frame_ms: 12.5 + i as f64,
                update_ms: 3.25,
                render_ms: 7.125,
                convert_ms: 0.0625,
                upload_bytes: 1 << 33,
                patches: PatchCounts {
                    staging: 1,
                    settling: 2,
                    fading: 3,
                    active: 4,
                    resting: 5,
                    reverting: 6,
                },
                particles_active: 7,
                particles_drawn: 8,
                objects: 9,
                sim_bytes: 10,
                rss_bytes: 11 << 20,
                gpu_bytes: 12,
                triangles: 13,
                interval_ms: 20.0,
                patch_frames_owed: 14,
                patch_frames_skipped: 15,
                patch_frames_stepped: 16,
                history_overflow: 17 + i,
                contact_passes: 18,
                heap_bytes: (19 << 20) + i,
            })
            .collect();
        for r in &rows {
            csv.write_row(r).unwrap();
        }
        assert_eq!(csv.read_back().unwrap(), rows);
        csv.finish().unwrap();
        // A cell that is not a number names its line and column.
        let text = std::fs::read_to_string(&path)
            .unwrap()
            .replacen(",9,", ",x,", 1);
        std::fs::write(&path, text).unwrap();
        let e = read_rows(&path).unwrap_err().to_string();
        assert!(e.contains("line 2: objects is not a number"), "{e}");
        std::fs::remove_dir_all(&dir).ok();
    }

    #[test]
    fn proc_status_parsing() {
        let s = "Name:\tx\nVmHWM:\t  2048 kB\nVmRSS:\t  1024 kB\n";
        assert_eq!(parse_status_kib(s, "VmRSS:"), Some(1024));
        assert_eq!(parse_status_kib(s, "VmHWM:"), Some(2048));
        assert_eq!(parse_status_kib(s, "VmSwap:"), None);
        if cfg!(target_os = "linux") {
            assert!(rss_bytes() > 0);
        }
    }

    #[test]
    fn event_lines_are_flat_objects() {
        let e = Event::new(1.5, Some(3), "patch_at_rest").with("particles", 120);
        let line = serde_json::to_string(&e).unwrap();
        let v: serde_json::Value = serde_json::from_str(&line).unwrap();
        assert_eq!(v["time_s"], 1.5);
        assert_eq!(v["patch"], 3);
        assert_eq!(v["kind"], "patch_at_rest");
        assert_eq!(v["particles"], 120);
    }
}
