//! Particle files of the `granterra convert` verbs: PLY and NumPy `.npy`.
//!
//! A [`ParticleSet`] is a list of particle centres in world metres with a body id and a frozen
//! flag each, and optionally the particle diameter and the patch it came from.
//!
//! - **PLY** ([`write_ply`], [`read_ply`]): written as `binary_little_endian 1.0`, one
//!   `vertex` element with `float x, y, z`, `uint body`, `uchar frozen`; the diameter and the
//!   patch travel in `comment` lines (`comment particle_diameter_m 0.25`,
//!   `comment patch center_m 10 10 size_m 10 particle_scale_m 0.25 depth_m 1`). The reader
//!   takes `ascii` and `binary_little_endian` files whose first element is `vertex` with
//!   scalar `x`, `y`, `z` of any PLY number type; `body` and `frozen` are optional (0 where
//!   absent); other scalar properties and later elements are skipped.
//! - **`.npy`** ([`write_npy`], [`read_npy`]): a 2-D float32 array of shape `(N, 3)` (x, y, z)
//!   or `(N, 4)` (x, y, z, frozen as 0 or 1), C order. The reader takes `<f4` and `<f8`; body
//!   ids are not stored (read as 0), nor are the diameter and the patch.
//!
//! [`read_particles`] and [`write_particles`] choose by extension (`.ply`, `.npy`,
//! case-insensitive). Writers go through a temporary file beside the target renamed into
//! place, so a failed write never leaves a half-written target. Every error names the file.

use std::fs::File;
use std::io::{BufRead, BufReader, BufWriter, Read, Write};
use std::path::{Path, PathBuf};

use super::patch::PatchSpec;
use super::to_granules::GranulePatch;
use crate::granular::GranularSim;
use crate::granular::state::granule_offsets;
use crate::heightfield::npy;
use crate::mesh::ParticleShell;

/// Most particles a file may declare (2^28).
pub const MAX_PARTICLES: usize = 1 << 28;

/// Particles as written by the conversion verbs (world metres).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct ParticleSet {
    /// Particle centres, world metres.
    pub positions: Vec<[f32; 3]>,
    /// Rigid body (granule, shell) of each particle.
    pub body: Vec<u32>,
    /// Whether each particle belongs to a frozen body (the boundary ring, the base layer).
    pub frozen: Vec<bool>,
    /// Particle diameter, metres, where known.
    pub diameter_m: Option<f32>,
    /// The patch the particles were converted from, where known.
    pub patch: Option<PatchSpec>,
}

impl ParticleSet {
    /// Number of particles.
    pub fn len(&self) -> usize {
        self.positions.len()
    }
    /// True when there are no particles.
    pub fn is_empty(&self) -> bool {
        self.positions.is_empty()
    }
}

/// Errors reading or writing particle files; each names the file.
#[derive(Debug, thiserror::Error)]
pub enum ParticleFileError {
    /// An operating-system error.
    #[error("{}: cannot {op}: {source}", path.display())]
    Io {
        /// The file.
        path: PathBuf,
        /// What was attempted.
        op: &'static str,
        /// The underlying error.
        source: std::io::Error,
    },
    /// The extension names no particle format.
    #[error("{}: unknown particle file extension (expected .ply or .npy)", path.display())]
    UnknownExtension {
        /// The file.
        path: PathBuf,
    },
    /// The file is not a particle file this reader understands.
    #[error("{}: {reason}", path.display())]
    Format {
        /// The file.
        path: PathBuf,
        /// What is wrong.
        reason: String,
    },
    /// A particle position is NaN or infinite.
    #[error("{}: particle {index} has a non-finite position", path.display())]
    NonFinite {
        /// The file.
        path: PathBuf,
        /// Index of the particle.
        index: usize,
    },
    /// The set's arrays differ in length, or an `.npy` column count other than 3 or 4.
    #[error("{}: {reason}", path.display())]
    Invalid {
        /// The file being written.
        path: PathBuf,
        /// What is wrong.
        reason: String,
    },
}

fn extension(path: &Path) -> Option<String> {
    path.extension()
        .and_then(|e| e.to_str())
        .map(str::to_ascii_lowercase)
}

/// Reads a `.ply` or `.npy` particle file (by extension).
pub fn read_particles(path: &Path) -> Result<ParticleSet, ParticleFileError> {
    match extension(path).as_deref() {
        Some("ply") => read_ply(path),
        Some("npy") => read_npy(path),
        _ => Err(ParticleFileError::UnknownExtension {
            path: path.to_owned(),
        }),
    }
}

/// Writes a `.ply` or `.npy` particle file (by extension); `npy_columns` (3 or 4) is the
/// `.npy` array's width.
pub fn write_particles(
    path: &Path,
    set: &ParticleSet,
    npy_columns: usize,
) -> Result<(), ParticleFileError> {
    match extension(path).as_deref() {
        Some("ply") => write_ply(path, set),
        Some("npy") => write_npy(path, set, npy_columns),
        _ => Err(ParticleFileError::UnknownExtension {
            path: path.to_owned(),
        }),
    }
}

fn check_set(path: &Path, set: &ParticleSet) -> Result<(), ParticleFileError> {
    let n = set.positions.len();
    if set.body.len() != n || set.frozen.len() != n {
        return Err(ParticleFileError::Invalid {
            path: path.to_owned(),
            reason: format!(
                "{n} positions but {} body ids and {} frozen flags",
                set.body.len(),
                set.frozen.len()
            ),
        });
    }
    if let Some(index) = set
        .positions
        .iter()
        .position(|p| !p.iter().all(|v| v.is_finite()))
    {
        return Err(ParticleFileError::NonFinite {
            path: path.to_owned(),
            index,
        });
    }
    Ok(())
}

/// Writes through a temporary file beside `path`, renamed into place on success.
fn write_atomic(
    path: &Path,
    body: impl FnOnce(&mut BufWriter<File>) -> std::io::Result<()>,
) -> Result<(), ParticleFileError> {
    use std::sync::atomic::{AtomicU64, Ordering};
    static COUNTER: AtomicU64 = AtomicU64::new(0);
    let io = |op: &'static str| {
        move |source: std::io::Error| ParticleFileError::Io {
            path: path.to_owned(),
            op,
            source,
        }
    };
    let name = path
        .file_name()
        .ok_or_else(|| ParticleFileError::Invalid {
            path: path.to_owned(),
            reason: "the path names no file".into(),
        })?
        .to_string_lossy();
    let tmp = path.with_file_name(format!(
        ".{name}.tmp-{}-{}",
        std::process::id(),
        COUNTER.fetch_add(1, Ordering::Relaxed)
    ));
    let result = (|| {
        let file = File::create(&tmp).map_err(io("create a temporary file beside it"))?;
        let mut w = BufWriter::new(file);
        body(&mut w).map_err(io("write"))?;
        w.flush().map_err(io("write"))?;
        drop(w);
        std::fs::rename(&tmp, path).map_err(io("rename into place"))
    })();
    if result.is_err() {
        let _ = std::fs::remove_file(&tmp);
    }
    result
}

/// Writes a binary little-endian PLY (see the module documentation).
pub fn write_ply(path: &Path, set: &ParticleSet) -> Result<(), ParticleFileError> {
    check_set(path, set)?;
    write_atomic(path, |w| {
        writeln!(w, "ply\nformat binary_little_endian 1.0")?;
        writeln!(w, "comment granterra particles, world metres")?;
        if let Some(d) = set.diameter_m {
            writeln!(w, "comment particle_diameter_m {d}")?;
        }
        if let Some(p) = set.patch {
            writeln!(
                w,
                "comment patch center_m {} {} size_m {} particle_scale_m {} depth_m {}",
                p.center_m[0], p.center_m[1], p.size_m, p.particle_scale_m, p.depth_m
            )?;
        }
        writeln!(w, "element vertex {}", set.len())?;
        writeln!(
            w,
            "property float x\nproperty float y\nproperty float z\nproperty uint body\n\
             property uchar frozen\nend_header"
        )?;
        let mut rec = Vec::with_capacity(17 * 4096);
        for (k, ((p, b), f)) in set
            .positions
            .iter()
            .zip(&set.body)
            .zip(&set.frozen)
            .enumerate()
        {
            for v in p {
                rec.extend_from_slice(&v.to_le_bytes());
            }
            rec.extend_from_slice(&b.to_le_bytes());
            rec.push(u8::from(*f));
            if k % 4096 == 4095 {
                w.write_all(&rec)?;
                rec.clear();
            }
        }
        w.write_all(&rec)
    })
}

/// A PLY scalar type.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum PlyType {
    I8,
    U8,
    I16,
    U16,
    I32,
    U32,
    F32,
    F64,
}

impl PlyType {
    fn parse(s: &str) -> Option<Self> {
        Some(match s {
            "char" | "int8" => Self::I8,
            "uchar" | "uint8" => Self::U8,
            "short" | "int16" => Self::I16,
            "ushort" | "uint16" => Self::U16,
            "int" | "int32" => Self::I32,
            "uint" | "uint32" => Self::U32,
            "float" | "float32" => Self::F32,
            "double" | "float64" => Self::F64,
            _ => return None,
        })
    }
    fn size(self) -> usize {
        match self {
            Self::I8 | Self::U8 => 1,
            Self::I16 | Self::U16 => 2,
            Self::I32 | Self::U32 | Self::F32 => 4,
            Self::F64 => 8,
        }
    }
    fn decode(self, b: &[u8]) -> f64 {
        match self {
            Self::I8 => f64::from(b[0] as i8),
            Self::U8 => f64::from(b[0]),
            Self::I16 => f64::from(i16::from_le_bytes([b[0], b[1]])),
            Self::U16 => f64::from(u16::from_le_bytes([b[0], b[1]])),
            Self::I32 => f64::from(i32::from_le_bytes([b[0], b[1], b[2], b[3]])),
            Self::U32 => f64::from(u32::from_le_bytes([b[0], b[1], b[2], b[3]])),
            Self::F32 => f64::from(f32::from_le_bytes([b[0], b[1], b[2], b[3]])),
            Self::F64 => f64::from_le_bytes(b[..8].try_into().unwrap_or([0; 8])),
        }
    }
}

/// Reads a PLY particle file (see the module documentation).
pub fn read_ply(path: &Path) -> Result<ParticleSet, ParticleFileError> {
    let bad = |reason: String| ParticleFileError::Format {
        path: path.to_owned(),
        reason,
    };
    let file = File::open(path).map_err(|source| ParticleFileError::Io {
        path: path.to_owned(),
        op: "open",
        source,
    })?;
    let file_len = file.metadata().map(|m| m.len()).unwrap_or(u64::MAX);
    let mut r = BufReader::new(file);
    let mut header_bytes = 0u64;
    let mut line = String::new();
    let mut next_line = |r: &mut BufReader<File>| -> Result<String, ParticleFileError> {
        line.clear();
        let n = r
            .by_ref()
            .take(4096)
            .read_line(&mut line)
            .map_err(|_| bad("the PLY header is not text".into()))?;
        if n == 0 {
            return Err(bad("the PLY header ends before `end_header`".into()));
        }
        header_bytes += n as u64;
        if header_bytes > 1 << 20 {
            return Err(bad("the PLY header is longer than 1 MiB".into()));
        }
        Ok(line.trim_end_matches(['\n', '\r']).to_owned())
    };
    if next_line(&mut r)?.trim() != "ply" {
        return Err(bad("not a PLY file (no `ply` magic line)".into()));
    }
    let mut ascii = None;
    let mut diameter_m = None;
    let mut patch = None;
    // Elements in order: name, count, scalar properties (name, type).
    let mut elements: Vec<(String, u64, Vec<(String, PlyType)>)> = Vec::new();
    loop {
        let l = next_line(&mut r)?;
        let words: Vec<&str> = l.split_whitespace().collect();
        match words.as_slice() {
            [] => {}
            ["end_header"] => break,
            ["format", "ascii", _] => ascii = Some(true),
            ["format", "binary_little_endian", _] => ascii = Some(false),
            ["format", f, ..] => {
                return Err(bad(format!(
                    "PLY format `{f}` is not read (ascii and binary_little_endian are)"
                )));
            }
            ["comment", "particle_diameter_m", v] => {
                diameter_m = v.parse::<f32>().ok().filter(|d| d.is_finite() && *d > 0.0);
            }
            ["comment", "patch", rest @ ..] => patch = parse_patch_comment(rest),
            ["comment", ..] | ["obj_info", ..] => {}
            ["element", name, count] => {
                let count: u64 = count
                    .parse()
                    .map_err(|_| bad(format!("element `{name}` has a bad count `{count}`")))?;
                elements.push(((*name).to_owned(), count, Vec::new()));
            }
            ["property", "list", ..] => {
                let Some(e) = elements.last() else {
                    return Err(bad("a property before any element".into()));
                };
                if e.0 == "vertex" || elements.len() == 1 {
                    return Err(bad(format!(
                        "list property in element `{}` is not read",
                        e.0
                    )));
                }
            }
            ["property", ty, name] => {
                let Some(e) = elements.last_mut() else {
                    return Err(bad("a property before any element".into()));
                };
                let t = PlyType::parse(ty)
                    .ok_or_else(|| bad(format!("property `{name}` has unknown type `{ty}`")))?;
                e.2.push(((*name).to_owned(), t));
            }
            _ => return Err(bad(format!("unreadable PLY header line `{l}`"))),
        }
    }
    let ascii = ascii.ok_or_else(|| bad("the PLY header has no `format` line".into()))?;
    let Some((name, count, props)) = elements.first() else {
        return Err(bad("the PLY file declares no element".into()));
    };
    if name != "vertex" {
        return Err(bad(format!(
            "the first PLY element is `{name}`, expected `vertex`"
        )));
    }
    let find = |n: &str| props.iter().position(|(p, _)| p == n);
    let (Some(ix), Some(iy), Some(iz)) = (find("x"), find("y"), find("z")) else {
        return Err(bad("the vertex element lacks x, y or z".into()));
    };
    let (ib, ifr) = (find("body"), find("frozen"));
    let stride: usize = props.iter().map(|(_, t)| t.size()).sum();
    let count = *count;
    if count > MAX_PARTICLES as u64 {
        return Err(bad(format!(
            "{count} vertices, more than the limit of {MAX_PARTICLES}"
        )));
    }
    if !ascii && count.saturating_mul(stride as u64) > file_len.saturating_sub(header_bytes) {
        return Err(bad(format!(
            "truncated: {count} vertices of {stride} bytes do not fit in the file"
        )));
    }
    let n = count as usize;
    let mut set = ParticleSet {
        positions: Vec::with_capacity(n),
        body: Vec::with_capacity(n),
        frozen: Vec::with_capacity(n),
        diameter_m,
        patch,
    };
    let mut values = vec![0.0f64; props.len()];
    let mut rec = vec![0u8; stride];
    let mut text = String::new();
    for k in 0..n {
        if ascii {
            text.clear();
            let got = r
                .read_line(&mut text)
                .map_err(|_| bad(format!("vertex {k} is not text")))?;
            let words: Vec<&str> = text.split_whitespace().collect();
            if got == 0 || words.len() < props.len() {
                return Err(bad(format!(
                    "vertex {k} has {} values, expected {} (truncated?)",
                    words.len(),
                    props.len()
                )));
            }
            for (v, w) in values.iter_mut().zip(&words) {
                *v = w
                    .parse()
                    .map_err(|_| bad(format!("vertex {k}: `{w}` is not a number")))?;
            }
        } else {
            r.read_exact(&mut rec)
                .map_err(|_| bad(format!("truncated at vertex {k} of {n}")))?;
            let mut off = 0;
            for (v, (_, t)) in values.iter_mut().zip(props) {
                *v = t.decode(&rec[off..off + t.size()]);
                off += t.size();
            }
        }
        let p = [values[ix] as f32, values[iy] as f32, values[iz] as f32];
        if !p.iter().all(|v| v.is_finite()) {
            return Err(ParticleFileError::NonFinite {
                path: path.to_owned(),
                index: k,
            });
        }
        set.positions.push(p);
        set.body
            .push(ib.map_or(0, |i| values[i].clamp(0.0, f64::from(u32::MAX)) as u32));
        set.frozen.push(ifr.is_some_and(|i| values[i] != 0.0));
    }
    Ok(set)
}

/// Parses `center_m X Z size_m S particle_scale_m P depth_m D`.
fn parse_patch_comment(words: &[&str]) -> Option<PatchSpec> {
    let mut it = words.iter();
    let mut spec = PatchSpec {
        center_m: [0.0; 2],
        size_m: 0.0,
        particle_scale_m: 0.0,
        depth_m: 0.0,
    };
    let num = |w: Option<&&str>| {
        w.and_then(|w| w.parse::<f32>().ok())
            .filter(|v| v.is_finite())
    };
    while let Some(&k) = it.next() {
        match k {
            "center_m" => spec.center_m = [num(it.next())?, num(it.next())?],
            "size_m" => spec.size_m = num(it.next())?,
            "particle_scale_m" => spec.particle_scale_m = num(it.next())?,
            "depth_m" => spec.depth_m = num(it.next())?,
            _ => return None,
        }
    }
    (spec.size_m > 0.0 && spec.particle_scale_m > 0.0 && spec.depth_m > 0.0).then_some(spec)
}

/// Writes an `(N, 3)` or `(N, 4)` float32 `.npy` (see the module documentation).
pub fn write_npy(path: &Path, set: &ParticleSet, columns: usize) -> Result<(), ParticleFileError> {
    check_set(path, set)?;
    if columns != 3 && columns != 4 {
        return Err(ParticleFileError::Invalid {
            path: path.to_owned(),
            reason: format!("{columns} .npy columns (3 or 4 are written)"),
        });
    }
    write_atomic(path, |w| {
        npy::write_header_f4(w, set.len(), columns)?;
        let mut buf = Vec::with_capacity(16 * 4096);
        for (k, (p, f)) in set.positions.iter().zip(&set.frozen).enumerate() {
            for v in p {
                buf.extend_from_slice(&v.to_le_bytes());
            }
            if columns == 4 {
                buf.extend_from_slice(&f32::from(u8::from(*f)).to_le_bytes());
            }
            if k % 4096 == 4095 {
                w.write_all(&buf)?;
                buf.clear();
            }
        }
        w.write_all(&buf)
    })
}

/// Reads an `(N, 3)` or `(N, 4)` `.npy` of particle positions (see the module documentation).
pub fn read_npy(path: &Path) -> Result<ParticleSet, ParticleFileError> {
    let bad = |reason: String| ParticleFileError::Format {
        path: path.to_owned(),
        reason,
    };
    let file = File::open(path).map_err(|source| ParticleFileError::Io {
        path: path.to_owned(),
        op: "open",
        source,
    })?;
    let file_len = file.metadata().map(|m| m.len()).unwrap_or(u64::MAX);
    let mut r = BufReader::new(file);
    let header = npy::read_header(&mut r).map_err(|e| match e {
        npy::HeaderError::Decode(s) | npy::HeaderError::Unsupported(s) => bad(s),
    })?;
    let [rows, cols] = header.shape;
    if cols != 3 && cols != 4 {
        return Err(bad(format!(
            "shape ({rows}, {cols}): particles are (N, 3) or (N, 4)"
        )));
    }
    if rows > MAX_PARTICLES as u64 {
        return Err(bad(format!(
            "{rows} particles, more than the limit of {MAX_PARTICLES}"
        )));
    }
    let size = header.dtype.size();
    let need = rows * cols * size as u64;
    if need > file_len.saturating_sub(header.data_offset) {
        return Err(bad(format!(
            "truncated: shape ({rows}, {cols}) needs {need} bytes of data"
        )));
    }
    let (n, c) = (rows as usize, cols as usize);
    let mut set = ParticleSet {
        positions: Vec::with_capacity(n),
        body: vec![0; n],
        frozen: Vec::with_capacity(n),
        diameter_m: None,
        patch: None,
    };
    let mut rec = vec![0u8; c * size];
    for k in 0..n {
        r.read_exact(&mut rec)
            .map_err(|_| bad(format!("truncated at row {k} of {n}")))?;
        let v = |i: usize| -> f64 {
            let b = &rec[i * size..(i + 1) * size];
            match header.dtype {
                npy::Dtype::F4 => f64::from(f32::from_le_bytes([b[0], b[1], b[2], b[3]])),
                npy::Dtype::F8 => f64::from_le_bytes(b.try_into().unwrap_or([0; 8])),
            }
        };
        let p = [v(0) as f32, v(1) as f32, v(2) as f32];
        if !p.iter().all(|x| x.is_finite()) {
            return Err(ParticleFileError::NonFinite {
                path: path.to_owned(),
                index: k,
            });
        }
        set.positions.push(p);
        set.frozen.push(c == 4 && v(3) != 0.0);
    }
    Ok(set)
}

impl ParticleSet {
    /// The particles of a converted patch as placed (before settling), world metres; body ids
    /// are the granules' upload order.
    pub fn from_patch(patch: &GranulePatch) -> Self {
        let mut set = Self::with_patch(patch, patch.particles());
        for (b, r) in patch.records().enumerate() {
            let q = glam::Quat::from_array(r.orientation);
            let p = glam::Vec3::from(r.position);
            for o in granule_offsets() {
                set.positions
                    .push(patch.frame.to_world(p + q * o).to_array());
                set.body.push(b as u32);
                set.frozen.push(r.frozen != 0);
            }
        }
        set
    }
    /// The particles of a patch's sim (e.g. after settling), world metres; body ids are the
    /// sim's.
    pub fn from_sim(patch: &GranulePatch, sim: &GranularSim) -> Self {
        let st = sim.state();
        let mut set = Self::with_patch(patch, st.particles.position.len());
        for b in 0..st.bodies.len() {
            let first = st.bodies.first_particle[b] as usize;
            let n = st.bodies.particle_count[b] as usize;
            for p in &st.particles.position[first..first + n] {
                set.positions
                    .push(patch.frame.to_world(p.truncate()).to_array());
                set.body.push(b as u32);
                set.frozen.push(st.bodies.frozen[b]);
            }
        }
        set
    }
    /// The particles of a shell, in the mesh's frame (centre of mass plus offset), one body.
    pub fn from_shell(shell: &ParticleShell) -> Self {
        let c = shell.center_of_mass_m;
        let positions: Vec<[f32; 3]> = shell
            .offsets_m
            .iter()
            .map(|o| [c[0] + o[0], c[1] + o[1], c[2] + o[2]])
            .collect();
        let n = positions.len();
        Self {
            positions,
            body: vec![0; n],
            frozen: vec![false; n],
            diameter_m: Some(shell.particle_diameter_m),
            patch: None,
        }
    }
    fn with_patch(patch: &GranulePatch, n: usize) -> Self {
        Self {
            positions: Vec::with_capacity(n),
            body: Vec::with_capacity(n),
            frozen: Vec::with_capacity(n),
            diameter_m: Some(patch.frame.scale_m),
            patch: Some(patch.spec),
        }
    }
    /// Positions as vectors (what the depth renders take).
    pub fn positions_vec3(&self) -> Vec<glam::Vec3> {
        self.positions
            .iter()
            .map(|&p| glam::Vec3::from(p))
            .collect()
    }
}
