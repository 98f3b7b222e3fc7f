//! The output folder of a run: created, marked as granterra's, never holding the inputs; and
//! the heightfield files written into it.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use granterra_core::heightfield::{Heightfield, io};
use granterra_core::metrics::{Event, EventLog, FrameRow, MetricsCsv, RunSummary, peak_rss_bytes};

/// Name of the marker file that says a folder was written by granterra.
pub const MARKER: &str = ".granterra-output";

/// A prepared output folder.
#[derive(Debug, Clone)]
pub struct OutputDir {
    root: PathBuf,
}

impl OutputDir {
    /// Creates `dir` (and its parents). A folder that exists must be empty or an earlier
    /// granterra output (its stale frames and particle files are removed); no input file may lie
    /// inside it, so nothing the user gave is ever overwritten.
    pub fn prepare(dir: &Path, inputs: &[&Path]) -> Result<Self> {
        if dir.exists() {
            if !dir.is_dir() {
                bail!("{}: --out exists and is not a folder", dir.display());
            }
            let mut entries = std::fs::read_dir(dir)
                .with_context(|| format!("{}: cannot list the output folder", dir.display()))?;
            let empty = entries.next().is_none();
            if !empty && !dir.join(MARKER).is_file() {
                bail!(
                    "{}: the output folder exists and was not written by granterra; \
                     choose another --out",
                    dir.display()
                );
            }
        }
        std::fs::create_dir_all(dir)
            .with_context(|| format!("{}: cannot create the output folder", dir.display()))?;
        let root_abs = dir
            .canonicalize()
            .with_context(|| format!("{}: cannot resolve the output folder", dir.display()))?;
        for input in inputs {
            if let Ok(abs) = input.canonicalize() {
                if abs.starts_with(&root_abs) {
                    bail!(
                        "{}: the input {} lies inside the output folder; choose another --out",
                        dir.display(),
                        input.display()
                    );
                }
            }
        }
        std::fs::write(dir.join(MARKER), "written by granterra; safe to delete\n")
            .with_context(|| format!("{}: cannot write into the output folder", dir.display()))?;
        let out = Self {
            root: dir.to_path_buf(),
        };
        out.remove_stale()?;
        Ok(out)
    }

    /// Removes the numbered files of an earlier run (frames, particle files, plots).
    fn remove_stale(&self) -> Result<()> {
        let stale = |dir: &Path, prefix: &str, ext: &str| -> Result<()> {
            let Ok(entries) = std::fs::read_dir(dir) else {
                return Ok(());
            };
            for e in entries.flatten() {
                let name = e.file_name().to_string_lossy().into_owned();
                if name.starts_with(prefix) && name.ends_with(ext) && e.path().is_file() {
                    std::fs::remove_file(e.path()).with_context(|| {
                        format!("{}: cannot remove a stale output file", e.path().display())
                    })?;
                }
            }
            Ok(())
        };
        stale(&self.root.join("frames"), "frame_", ".png")?;
        stale(&self.root, "particles_", ".ply")?;
        stale(&self.root.join("plots"), "", ".png")
    }

    /// The folder.
    pub fn root(&self) -> &Path {
        &self.root
    }

    /// A file in the folder.
    pub fn file(&self, name: &str) -> PathBuf {
        self.root.join(name)
    }

    /// A sub-folder, created.
    pub fn subdir(&self, name: &str) -> Result<PathBuf> {
        let p = self.root.join(name);
        std::fs::create_dir_all(&p)
            .with_context(|| format!("{}: cannot create the folder", p.display()))?;
        Ok(p)
    }
}

/// Writes `heightfield.npy` (float32, rows along z) and `heightfield.json` (size, cell size,
/// origin, height range) into the folder.
pub fn write_heightfield(out: &OutputDir, hf: &Heightfield) -> Result<()> {
    let npy = out.file("heightfield.npy");
    io::save_npy(hf, &npy)?;
    let (lo, hi) = hf
        .data()
        .iter()
        .fold((f32::INFINITY, f32::NEG_INFINITY), |(a, b), &h| {
            (a.min(h), b.max(h))
        });
    let meta = serde_json::json!({
        "file": "heightfield.npy",
        "dtype": "float32",
        "layout": "rows along z: heights[z][x], sample (x, z) at world (origin_m[0] + x * cell_size_m, h, origin_m[1] + z * cell_size_m)",
        "width": hf.width(),
        "depth": hf.depth(),
        "cell_size_m": hf.cell_size(),
        "origin_m": hf.origin(),
        "min_height_m": lo,
        "max_height_m": hi,
    });
    let json = out.file("heightfield.json");
    std::fs::write(&json, serde_json::to_string_pretty(&meta)? + "\n")
        .with_context(|| format!("{}: cannot write", json.display()))?;
    Ok(())
}

/// Writes a binary little-endian PLY of particle centres (world metres) with one body id each:
/// one `vertex` element with `float x, y, z` and `uint body`, and `comment` lines for the
/// particle diameter and whatever `comments` add. Returns the number of particles written.
pub fn write_particles_ply(
    path: &Path,
    positions_m: &[[f32; 3]],
    body_ids: &[u32],
    diameter_m: f32,
    comments: &[String],
) -> Result<usize> {
    use std::io::Write;
    if body_ids.len() != positions_m.len() {
        bail!(
            "{}: {} body ids for {} particles",
            path.display(),
            body_ids.len(),
            positions_m.len()
        );
    }
    let write = || -> std::io::Result<()> {
        let mut w = std::io::BufWriter::new(std::fs::File::create(path)?);
        writeln!(w, "ply\nformat binary_little_endian 1.0")?;
        writeln!(w, "comment written by granterra")?;
        writeln!(w, "comment particle_diameter_m {diameter_m}")?;
        for c in comments {
            writeln!(w, "comment {}", c.replace('\n', " "))?;
        }
        writeln!(w, "element vertex {}", positions_m.len())?;
        writeln!(
            w,
            "property float x\nproperty float y\nproperty float z\nproperty uint body\nend_header"
        )?;
        for (p, b) in positions_m.iter().zip(body_ids) {
            for v in p {
                w.write_all(&v.to_le_bytes())?;
            }
            w.write_all(&b.to_le_bytes())?;
        }
        w.flush()
    };
    write().with_context(|| format!("{}: cannot write the particles", path.display()))?;
    Ok(positions_m.len())
}

/// The files every run writes whatever it simulated, in its output folder's root.
pub const RUN_FILES: [&str; 5] = [
    "metrics.csv",
    "events.jsonl",
    "summary.json",
    "heightfield.npy",
    "heightfield.json",
];

/// The end both kinds of run share: the plots, the `finished` event, the metrics and event
/// files closed, and `summary.json` from the rows (`fill` sets the run's own fields; the peak
/// memory, event count and file list are set here). `files` lists what was written so far;
/// returns the summary as written.
#[allow(clippy::too_many_arguments)] // the run's open files and its summary hook, once
pub fn finish_outputs(
    out: &OutputDir,
    rows: &[FrameRow],
    mut files: Vec<String>,
    frames_written: u64,
    mut log: EventLog,
    csv: MetricsCsv,
    finished: Event,
    fill: impl FnOnce(&mut RunSummary),
) -> Result<RunSummary> {
    let plot_dir = out.subdir("plots")?;
    for p in crate::plots::write_plots(rows, &plot_dir)? {
        if let Ok(rel) = p.strip_prefix(out.root()) {
            files.push(rel.display().to_string());
        }
    }
    if frames_written > 0 {
        files.push(format!("frames/ ({frames_written} PNG)"));
    }
    log.log(&finished)?;
    let event_count = log.count();
    csv.finish()?;
    log.finish()?;

    let mut summary = RunSummary::from_rows(rows);
    fill(&mut summary);
    summary.rss_peak_bytes = summary.rss_peak_bytes.max(peak_rss_bytes());
    summary.events = event_count;
    summary.files = files;
    summary.write(&out.file("summary.json"))?;
    Ok(summary)
}
