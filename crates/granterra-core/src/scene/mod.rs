//! The scene TOML schema: terrain, material, camera, manager, objects, patches, blocks,
//! experiment, run.
//!
//! Every field has a default, so an empty file is a valid scene. Every table refuses unknown
//! fields. [`Scene::load`] parses and validates a file; errors are one line naming the file, the
//! field and the problem, e.g.
//! `scenes/x.toml: unknown field `hieght` in [terrain] (line 3); expected one of …`.
//!
//! Paths inside a scene (`terrain.heightmap`, `object.mesh`) are relative to the scene file and
//! are resolved by [`Scene::load`].
//!
//! ```toml
//! [terrain]                  # or [terrain.generate] with a generator spec
//! heightmap = "../assets/terrain/dunes16.png"
//! cell_size_m = 1.0
//! height_range_m = [0.0, 60.0]
//! [camera]
//! position = [0.0, 80.0, 0.0]
//! look_at = [256.0, 0.0, 256.0]   # or path = [[t, x, y, z, lx, ly, lz], …]
//! [run]
//! seconds = 10.0
//! ```

use std::path::{Path, PathBuf};

use glam::Vec3;
use serde::Deserialize;

use crate::granular::experiment::ExperimentSpec;
use crate::granular::{BlockSpec, GranularError, MaterialSpec};
use crate::heightfield::generate::GeneratorSpec;
use crate::heightfield::{Heightfield, HeightfieldError, io};

mod manager;

pub use manager::{DEFAULT_SCALE_BANDS, ManagerSpec, TriggerSpec, scale_for_distance};

/// Errors of loading and validating a scene.
#[derive(Debug, thiserror::Error)]
pub enum SceneError {
    /// The scene file could not be read.
    #[error("{}: cannot read the scene: {source}", file.display())]
    Read {
        /// The scene file.
        file: PathBuf,
        /// The I/O error.
        source: std::io::Error,
    },
    /// The TOML is malformed, a field is unknown or has the wrong type (one-line message with
    /// the table, the key and the line).
    #[error("{}: {message}", file.display())]
    Parse {
        /// The scene file.
        file: PathBuf,
        /// What is wrong, where.
        message: String,
    },
    /// A field holds a value outside its valid range.
    #[error("{}: {field}: {problem}", file.display())]
    Invalid {
        /// The scene file.
        file: PathBuf,
        /// The field path, e.g. `terrain.cell_size_m` or `block[2].radius_m`.
        field: String,
        /// What is wrong with it.
        problem: String,
    },
    /// A file named by a field does not exist.
    #[error("{}: {field}: file not found: {}", file.display(), path.display())]
    MissingFile {
        /// The scene file.
        file: PathBuf,
        /// The field naming the file.
        field: String,
        /// The resolved path that does not exist.
        path: PathBuf,
    },
    /// The terrain could not be loaded or generated.
    #[error("{}: {field}: {message}", file.display())]
    Terrain {
        /// The scene file.
        file: PathBuf,
        /// `terrain.heightmap` or `terrain.generate`.
        field: String,
        /// The heightfield subsystem's message (it names the heightmap file where it has one).
        message: String,
    },
}

/// A parsed, validated scene.
#[derive(Debug, Clone, Default, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Scene {
    /// The file the scene came from (set by [`Scene::load`]; not a TOML field).
    #[serde(skip)]
    pub source: PathBuf,
    /// The terrain heightfield: loaded from a file or generated.
    pub terrain: TerrainSpec,
    /// The granular material of patches and blocks.
    pub material: MaterialSpec,
    /// The terrain manager's settings and how the world triggers patches (`[manager]`).
    pub manager: ManagerSpec,
    /// The camera: fixed or along a path.
    pub camera: CameraSpec,
    /// Dynamic objects dropped onto the terrain (`[[object]]`).
    #[serde(rename = "object")]
    pub objects: Vec<ObjectSpec>,
    /// Patches placed by hand (`[[patch]]`).
    #[serde(rename = "patch")]
    pub patches: Vec<PatchSpec>,
    /// Blocks of granules on flat ground for laboratory set-ups (`[[block]]`).
    #[serde(rename = "block")]
    pub blocks: Vec<BlockSpec>,
    /// A laboratory experiment (pour, cylinder or channel collapse) on the CPU stepper
    /// (`[experiment]`, `kind` names it); a scene with one has no blocks, objects or patches.
    pub experiment: Option<ExperimentSpec>,
    /// Run settings used by `granterra run` unless the command line overrides them.
    pub run: RunSpec,
}

/// `[terrain]`: where the heightfield comes from and how it maps to metres.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct TerrainSpec {
    /// A greyscale PNG (8/16-bit), float32 TIFF or `.npy` heightmap, relative to the scene file
    /// (resolved to a full path by [`Scene::load`]). (default: none; the generator is used)
    pub heightmap: Option<PathBuf>,
    /// A seeded generator (`[terrain.generate]`: kind, size, cell_size_m, seed, amplitude_m,
    /// wavelength_m, …; see [`GeneratorSpec`]); used when no heightmap is given, with its own
    /// `cell_size_m`. (default: the generator's defaults, 512 x 512 fBm)
    pub generate: Option<GeneratorSpec>,
    /// Distance between neighbouring samples of the heightmap, metres. (default: 1.0)
    pub cell_size_m: f32,
    /// Heights an integer image's 0 and its maximum value map to, metres.
    /// (default: [0.0, 60.0])
    pub height_range_m: [f32; 2],
    /// Whether float heightmaps (TIFF, `.npy`) are also mapped onto `height_range_m` (as
    /// fractions); otherwise they hold metres. (default: false)
    pub scale_float_heights: bool,
    /// World (x, z) of sample (0, 0), metres. (default: [0.0, 0.0])
    pub origin_m: [f32; 2],
}

impl Default for TerrainSpec {
    fn default() -> Self {
        Self {
            heightmap: None,
            generate: None,
            cell_size_m: 1.0,
            height_range_m: [0.0, 60.0],
            scale_float_heights: false,
            origin_m: [0.0, 0.0],
        }
    }
}

/// `[camera]`: a fixed camera (`position`, `look_at`), a path, or (neither) a view of the whole
/// terrain from a corner.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct CameraSpec {
    /// Eye position, metres. (default: none, framed from the terrain)
    pub position: Option<[f32; 3]>,
    /// Point looked at, metres. (default: none, the terrain's centre)
    pub look_at: Option<[f32; 3]>,
    /// Key poses `[t, x, y, z, lx, ly, lz]` (time in seconds, eye, point looked at), with
    /// strictly increasing times, interpolated linearly. (default: empty)
    pub path: Vec<[f32; 7]>,
    /// Vertical field of view, degrees. (default: 60.0)
    pub fov_deg: f32,
}

impl Default for CameraSpec {
    fn default() -> Self {
        Self {
            position: None,
            look_at: None,
            path: Vec::new(),
            fov_deg: 60.0,
        }
    }
}

/// A camera pose: eye and point looked at, metres.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CameraPose {
    /// Eye position.
    pub eye: Vec3,
    /// Point looked at.
    pub target: Vec3,
}

impl CameraSpec {
    /// The pose at time `t` seconds: the path interpolated linearly (held before the first and
    /// after the last key), else the fixed pose; `frame` supplies the whole-terrain view for
    /// whatever is not given.
    pub fn pose_at(&self, t: f32, frame: CameraPose) -> CameraPose {
        if let Some(first) = self.path.first() {
            let key = |k: &[f32; 7]| CameraPose {
                eye: Vec3::new(k[1], k[2], k[3]),
                target: Vec3::new(k[4], k[5], k[6]),
            };
            if t <= first[0] || self.path.len() == 1 {
                return key(first);
            }
            for w in self.path.windows(2) {
                let (a, b) = (&w[0], &w[1]);
                if t <= b[0] {
                    let s = ((t - a[0]) / (b[0] - a[0])).clamp(0.0, 1.0);
                    let (ka, kb) = (key(a), key(b));
                    return CameraPose {
                        eye: ka.eye.lerp(kb.eye, s),
                        target: ka.target.lerp(kb.target, s),
                    };
                }
            }
            return key(self.path.last().unwrap());
        }
        CameraPose {
            eye: self.position.map(Vec3::from).unwrap_or(frame.eye),
            target: self.look_at.map(Vec3::from).unwrap_or(frame.target),
        }
    }

    /// Time of the last path key, seconds (0 for a fixed camera).
    pub fn path_duration(&self) -> f32 {
        self.path.last().map_or(0.0, |k| k[0])
    }
}

/// The view of a whole heightfield from a corner: the eye outside the (0, 0) corner, above the
/// highest sample, looking at the centre. Used when the scene gives no camera.
pub fn frame_terrain(hf: &Heightfield) -> CameraPose {
    let [ox, oz] = hf.origin();
    let [ex, ez] = hf.extent();
    let (lo, hi) = hf
        .data()
        .iter()
        .fold((f32::INFINITY, f32::NEG_INFINITY), |(lo, hi), &h| {
            (lo.min(h), hi.max(h))
        });
    let span = ex.max(ez).max(1.0);
    let centre = Vec3::new(ox + 0.5 * ex, 0.5 * (lo + hi), oz + 0.5 * ez);
    CameraPose {
        eye: Vec3::new(ox - 0.15 * ex, hi + 0.35 * span, oz - 0.15 * ez),
        target: centre,
    }
}

/// `[[object]]`: a dynamic rigid object (parsed and validated; spawned by the manager).
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ObjectSpec {
    /// Triangle mesh (`.obj`), relative to the scene file (resolved by [`Scene::load`]).
    /// Required.
    pub mesh: PathBuf,
    /// Uniform scale applied to the mesh. (default: 1.0)
    pub scale: f32,
    /// Density, kg/m³. (default: 700.0)
    pub density_kg_m3: f32,
    /// Initial position of the mesh origin, metres. (default: [0.0, 10.0, 0.0])
    pub position: [f32; 3],
    /// Initial velocity, m/s. (default: [0.0, 0.0, 0.0])
    pub velocity: [f32; 3],
    /// Initial orientation: rotations about the world x, y and z axes, degrees, applied in
    /// that order (x first), about the mesh origin. (default: [0.0, 0.0, 0.0])
    pub rotation_deg: [f32; 3],
    /// Time the object appears, seconds. (default: 0.0)
    pub spawn_at_s: f32,
    /// Time between repetitions of the object, seconds; 0 spawns it once. (default: 0.0)
    pub repeat_every_s: f32,
    /// How many times the object is spawned in all (with `repeat_every_s` > 0). (default: 1)
    pub repeat_count: u32,
    /// Offset of each repetition's position from the previous one's, metres.
    /// (default: [0.0, 0.0, 0.0])
    pub repeat_step_m: [f32; 3],
}

/// One spawn of an `[[object]]` (its repetitions expanded).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ObjectSpawn {
    /// Index of the `[[object]]` table.
    pub object: usize,
    /// Which repetition (0 for the first).
    pub repetition: u32,
    /// Time it appears, seconds.
    pub time_s: f32,
    /// Position of the mesh origin, metres.
    pub position: [f32; 3],
    /// Velocity, m/s.
    pub velocity: [f32; 3],
    /// Orientation: rotations about the world x, y and z axes, degrees, x first.
    pub rotation_deg: [f32; 3],
}

impl ObjectSpec {
    /// Number of spawns: `repeat_count` when `repeat_every_s` > 0, else 1.
    pub fn spawn_count(&self) -> u32 {
        if self.repeat_every_s > 0.0 {
            self.repeat_count
        } else {
            1
        }
    }
}

impl Default for ObjectSpec {
    fn default() -> Self {
        Self {
            mesh: PathBuf::new(),
            scale: 1.0,
            density_kg_m3: 700.0,
            position: [0.0, 10.0, 0.0],
            velocity: [0.0; 3],
            rotation_deg: [0.0; 3],
            spawn_at_s: 0.0,
            repeat_every_s: 0.0,
            repeat_count: 1,
            repeat_step_m: [0.0; 3],
        }
    }
}

/// `[[patch]]`: a patch placed by hand, not triggered by contact (parsed and validated).
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PatchSpec {
    /// Centre (x, z), metres. (default: [0.0, 0.0])
    pub center: [f32; 2],
    /// Side of the square patch, metres. (default: 16.0)
    pub size_m: f32,
    /// Particle diameter in the world, metres; absent, it comes from the camera distance at
    /// lease time (`[manager] scale_bands`, or `[manager] particle_scale_m`). (default: none)
    pub particle_scale_m: Option<f32>,
}

impl Default for PatchSpec {
    fn default() -> Self {
        Self {
            center: [0.0, 0.0],
            size_m: 16.0,
            particle_scale_m: None,
        }
    }
}

/// `[run]`: defaults for `granterra run` (the command line overrides them).
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RunSpec {
    /// Simulated time, seconds (50 frames of 20 ms per second). (default: 10.0)
    pub seconds: f64,
    /// Write a PNG frame every this many frames; 0 writes none. (default: 25)
    pub frames_every: u32,
    /// Image width, pixels. (default: 1280)
    pub width: u32,
    /// Image height, pixels. (default: 720)
    pub height: u32,
    /// Seed of the simulation's random choices. (default: 1)
    pub seed: u64,
    /// `[run.animation]`: an animated GIF of a stretch of the run (world scenes with
    /// rendering; none by default).
    pub animation: Option<AnimationSpec>,
}

impl Default for RunSpec {
    fn default() -> Self {
        Self {
            seconds: 10.0,
            frames_every: 25,
            width: 1280,
            height: 720,
            seed: 1,
            animation: None,
        }
    }
}

/// `[run.animation]`: `animation.gif` in the output folder, one frame every `every_frames`
/// simulated frames from `from_s` to `to_s`, scaled to `width` pixels, played at `delay_ms` a
/// frame, looping.
#[derive(Debug, Clone, Copy, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct AnimationSpec {
    /// First frame, simulated seconds. (default: 0.0)
    pub from_s: f64,
    /// Last frame, simulated seconds (at most the run's end). (default: 10.0)
    pub to_s: f64,
    /// Simulated frames (of 20 ms) between two frames of the animation. (default: 25)
    pub every_frames: u32,
    /// Width of the animation, pixels (the height keeps the frame's aspect). (default: 480)
    pub width: u32,
    /// Time each frame is shown, milliseconds (GIF keeps hundredths). (default: 100)
    pub delay_ms: u32,
}

impl Default for AnimationSpec {
    fn default() -> Self {
        Self {
            from_s: 0.0,
            to_s: 10.0,
            every_frames: 25,
            width: 480,
            delay_ms: 100,
        }
    }
}

impl AnimationSpec {
    /// Most frames an animation may hold.
    pub const MAX_FRAMES: f64 = 2000.0;

    /// Whether frame `frame` (20 ms frames from 0, ending at simulated time `t_s`) is one of
    /// the animation's.
    pub fn takes(&self, frame: u64, t_s: f64) -> bool {
        t_s >= self.from_s - 1e-9
            && t_s <= self.to_s + 1e-9
            && frame % u64::from(self.every_frames.max(1)) == 0
    }
}

/// Largest accepted image side, pixels.
pub const MAX_IMAGE_SIDE: u32 = 16_384;

impl Scene {
    /// Reads, parses and validates a scene file; relative paths in it are resolved against the
    /// file's folder, and files it names must exist.
    pub fn load(path: &Path) -> Result<Scene, SceneError> {
        let text = std::fs::read_to_string(path).map_err(|source| SceneError::Read {
            file: path.to_path_buf(),
            source,
        })?;
        let base = path.parent().unwrap_or(Path::new("."));
        Self::parse(&text, path, base)
    }

    /// Parses and validates scene text; `file` names it in errors, `base` is the folder its
    /// relative paths are resolved against.
    pub fn parse(text: &str, file: &Path, base: &Path) -> Result<Scene, SceneError> {
        let mut scene: Scene = toml::from_str(text).map_err(|e| SceneError::Parse {
            file: file.to_path_buf(),
            message: one_line_toml_error(&e, text),
        })?;
        scene.source = file.to_path_buf();
        scene.resolve_paths(base);
        scene.validate()?;
        Ok(scene)
    }

    /// The scene's name: the file stem (`scenes/dunes.toml` is `dunes`).
    pub fn name(&self) -> String {
        self.source
            .file_stem()
            .map(|s| s.to_string_lossy().into_owned())
            .filter(|s| !s.is_empty())
            .unwrap_or_else(|| "scene".to_owned())
    }

    fn resolve_paths(&mut self, base: &Path) {
        if let Some(p) = &mut self.terrain.heightmap {
            if p.is_relative() {
                *p = base.join(&*p);
            }
        }
        for o in &mut self.objects {
            if o.mesh.is_relative() && !o.mesh.as_os_str().is_empty() {
                o.mesh = base.join(&o.mesh);
            }
        }
    }

    fn generator_error(&self, e: HeightfieldError) -> SceneError {
        match e {
            HeightfieldError::InvalidOption { field, reason } => {
                self.invalid(format!("terrain.generate.{field}"), reason)
            }
            e => SceneError::Terrain {
                file: self.source.clone(),
                field: "terrain.generate".into(),
                message: e.to_string(),
            },
        }
    }

    fn invalid(&self, field: impl Into<String>, problem: impl Into<String>) -> SceneError {
        SceneError::Invalid {
            file: self.source.clone(),
            field: field.into(),
            problem: problem.into(),
        }
    }

    /// Checks every number and every named file; the error names the first bad field.
    pub fn validate(&self) -> Result<(), SceneError> {
        let v = Validator { scene: self };
        let t = &self.terrain;
        if t.heightmap.is_some() && t.generate.is_some() {
            return Err(self.invalid(
                "terrain",
                "give either `heightmap` or [terrain.generate], not both",
            ));
        }
        if let Some(p) = &t.heightmap {
            if !p.is_file() {
                return Err(SceneError::MissingFile {
                    file: self.source.clone(),
                    field: "terrain.heightmap".into(),
                    path: p.clone(),
                });
            }
        }
        if let Some(g) = &t.generate {
            g.validate().map_err(|e| self.generator_error(e))?;
        }
        v.positive("terrain.cell_size_m", t.cell_size_m)?;
        v.finite_all("terrain.height_range_m", &t.height_range_m)?;
        if t.height_range_m[1] <= t.height_range_m[0] {
            return Err(self.invalid(
                "terrain.height_range_m",
                format!(
                    "the top {} is not above the bottom {}",
                    t.height_range_m[1], t.height_range_m[0]
                ),
            ));
        }
        v.finite_all("terrain.origin_m", &t.origin_m)?;

        self.validate_manager()?;

        let c = &self.camera;
        if !(c.fov_deg.is_finite() && c.fov_deg > 1.0 && c.fov_deg < 179.0) {
            return Err(self.invalid(
                "camera.fov_deg",
                format!("{} is not between 1 and 179 degrees", c.fov_deg),
            ));
        }
        if let Some(p) = &c.position {
            v.finite_all("camera.position", p)?;
        }
        if let Some(p) = &c.look_at {
            v.finite_all("camera.look_at", p)?;
        }
        if let (Some(p), Some(l)) = (&c.position, &c.look_at) {
            if p == l {
                return Err(self.invalid("camera.look_at", "equals camera.position"));
            }
        }
        if !c.path.is_empty() && (c.position.is_some() || c.look_at.is_some()) {
            return Err(self.invalid(
                "camera.path",
                "give either a path or position/look_at, not both",
            ));
        }
        for (i, k) in c.path.iter().enumerate() {
            let f = format!("camera.path[{i}]");
            v.finite_all(&f, k)?;
            if k[0] < 0.0 {
                return Err(self.invalid(f, format!("time {} is negative", k[0])));
            }
            if k[1..4] == k[4..7] {
                return Err(self.invalid(f, "the eye equals the point looked at"));
            }
            if i > 0 && k[0] <= c.path[i - 1][0] {
                return Err(self.invalid(
                    f,
                    format!(
                        "time {} does not follow {} (times must increase)",
                        k[0],
                        c.path[i - 1][0]
                    ),
                ));
            }
        }

        for (i, o) in self.objects.iter().enumerate() {
            let f = |name: &str| format!("object[{i}].{name}");
            if o.mesh.as_os_str().is_empty() {
                return Err(self.invalid(f("mesh"), "is required"));
            }
            if !o.mesh.is_file() {
                return Err(SceneError::MissingFile {
                    file: self.source.clone(),
                    field: f("mesh"),
                    path: o.mesh.clone(),
                });
            }
            v.positive(&f("scale"), o.scale)?;
            v.positive(&f("density_kg_m3"), o.density_kg_m3)?;
            v.finite_all(&f("position"), &o.position)?;
            v.finite_all(&f("velocity"), &o.velocity)?;
            v.finite_all(&f("rotation_deg"), &o.rotation_deg)?;
            v.non_negative(&f("spawn_at_s"), o.spawn_at_s)?;
            v.non_negative(&f("repeat_every_s"), o.repeat_every_s)?;
            if o.repeat_count == 0 {
                return Err(self.invalid(f("repeat_count"), "must be at least 1"));
            }
            if o.repeat_count > 100_000 {
                return Err(self.invalid(
                    f("repeat_count"),
                    format!("{} repetitions is absurdly many", o.repeat_count),
                ));
            }
            v.finite_all(&f("repeat_step_m"), &o.repeat_step_m)?;
        }
        for (i, p) in self.patches.iter().enumerate() {
            let f = |name: &str| format!("patch[{i}].{name}");
            v.finite_all(&f("center"), &p.center)?;
            v.positive(&f("size_m"), p.size_m)?;
            if let Some(s) = p.particle_scale_m {
                v.positive(&f("particle_scale_m"), s)?;
                if s * 2.0 > p.size_m {
                    return Err(self.invalid(
                        f("particle_scale_m"),
                        format!("{s} is more than half of the patch size {}", p.size_m),
                    ));
                }
            }
        }

        let r = &self.run;
        if !(r.seconds.is_finite() && r.seconds > 0.0) {
            return Err(self.invalid(
                "run.seconds",
                format!("{} is not a positive finite number", r.seconds),
            ));
        }
        if r.seconds > 1.0e6 {
            return Err(self.invalid("run.seconds", format!("{} is absurdly long", r.seconds)));
        }
        // An object the scene's own run never drops is a mistake (a shorter --seconds is not).
        if let Some(i) = self
            .objects
            .iter()
            .position(|o| f64::from(o.spawn_at_s) >= r.seconds)
        {
            return Err(self.invalid(
                format!("object[{i}].spawn_at_s"),
                format!(
                    "{} s is past the end of the run (run.seconds {})",
                    self.objects[i].spawn_at_s, r.seconds
                ),
            ));
        }
        for (name, side) in [("run.width", r.width), ("run.height", r.height)] {
            if side == 0 || side > MAX_IMAGE_SIDE {
                return Err(self.invalid(
                    name,
                    format!("{side} is not between 1 and {MAX_IMAGE_SIDE} pixels"),
                ));
            }
        }
        if let Some(a) = &r.animation {
            self.validate_animation(a)?;
        }
        self.validate_specs()
    }

    /// `[run.animation]`: a stretch inside the run, a frame step, a width and a delay in range,
    /// at most [`AnimationSpec::MAX_FRAMES`] frames.
    fn validate_animation(&self, a: &AnimationSpec) -> Result<(), SceneError> {
        let seconds = self.run.seconds;
        if !(a.from_s.is_finite() && a.from_s >= 0.0 && a.from_s < seconds) {
            return Err(self.invalid(
                "run.animation.from_s",
                format!("{} is not a time in the run (0 to {seconds} s)", a.from_s),
            ));
        }
        if !(a.to_s.is_finite() && a.to_s > a.from_s && a.to_s <= seconds) {
            return Err(self.invalid(
                "run.animation.to_s",
                format!(
                    "{} is not after from_s ({}) and within the run ({seconds} s)",
                    a.to_s, a.from_s
                ),
            ));
        }
        if a.every_frames == 0 {
            return Err(self.invalid("run.animation.every_frames", "must be at least 1"));
        }
        let frames = (a.to_s - a.from_s)
            / (f64::from(crate::granular::FRAME_DT) * f64::from(a.every_frames));
        if frames > AnimationSpec::MAX_FRAMES {
            return Err(self.invalid(
                "run.animation.every_frames",
                format!(
                    "{frames:.0} frames is more than {}",
                    AnimationSpec::MAX_FRAMES
                ),
            ));
        }
        if !(16..=4096).contains(&a.width) {
            return Err(self.invalid(
                "run.animation.width",
                format!("{} is not between 16 and 4096 pixels", a.width),
            ));
        }
        if !(10..=10_000).contains(&a.delay_ms) {
            return Err(self.invalid(
                "run.animation.delay_ms",
                format!("{} is not between 10 and 10000 ms", a.delay_ms),
            ));
        }
        Ok(())
    }

    /// Validation of the tables whose types belong to the granular subsystem: the material
    /// resolves, and every block's numbers are finite and positive where they must be (that a
    /// block lies on its ground is checked when the simulation is built).
    fn validate_specs(&self) -> Result<(), SceneError> {
        self.material
            .resolve()
            .map_err(|e| self.granular_error(e))?;
        for (i, b) in self.blocks.iter().enumerate() {
            b.validate(i).map_err(|e| self.granular_error(e))?;
        }
        if let Some(e) = &self.experiment {
            e.validate().map_err(|e| self.granular_error(e))?;
            let others = [
                ("block", !self.blocks.is_empty()),
                ("object", !self.objects.is_empty()),
                ("patch", !self.patches.is_empty()),
            ];
            if let Some((table, _)) = others.iter().find(|(_, there)| *there) {
                return Err(self.invalid(
                    "experiment",
                    format!("an experiment scene has no [[{table}]] tables"),
                ));
            }
        }
        if let Some(first) = self.blocks.first() {
            let s0 = first.particle_scale_m();
            if let Some(i) = self.blocks.iter().position(|b| b.particle_scale_m() != s0) {
                return Err(self.invalid(
                    format!("block[{i}].particle_scale_m"),
                    format!(
                        "{} differs from block[0]'s {s0} (the blocks of a scene share one sim)",
                        self.blocks[i].particle_scale_m()
                    ),
                ));
            }
        }
        Ok(())
    }

    /// Every spawn of every `[[object]]`, repetitions expanded, ordered by time (ties keep the
    /// table order).
    pub fn object_spawns(&self) -> Vec<ObjectSpawn> {
        let mut out = Vec::new();
        for (i, o) in self.objects.iter().enumerate() {
            for k in 0..o.spawn_count() {
                let kf = k as f32;
                out.push(ObjectSpawn {
                    object: i,
                    repetition: k,
                    time_s: o.spawn_at_s + kf * o.repeat_every_s,
                    position: [0, 1, 2].map(|a| o.position[a] + kf * o.repeat_step_m[a]),
                    velocity: o.velocity,
                    rotation_deg: o.rotation_deg,
                });
            }
        }
        out.sort_by(|a, b| a.time_s.total_cmp(&b.time_s));
        out
    }

    /// Maps an error of the granular subsystem (which names its field) to a scene error.
    pub fn granular_error(&self, e: GranularError) -> SceneError {
        match e {
            GranularError::InvalidParameter {
                field,
                value,
                reason,
            } => self.invalid(field, format!("{value}: {reason}")),
            GranularError::BlockOutside { field, reason } => self.invalid(field, reason),
            e => self.invalid("block", e.to_string()),
        }
    }

    /// Loads or generates the terrain heightfield, with the scene's origin.
    pub fn build_heightfield(&self) -> Result<Heightfield, SceneError> {
        let t = &self.terrain;
        let mut hf = if let Some(path) = &t.heightmap {
            let opts = io::LoadOptions {
                cell_size_m: t.cell_size_m,
                height_range_m: t.height_range_m,
                scale_float_heights: t.scale_float_heights,
            };
            io::load(path, &opts).map_err(|e| SceneError::Terrain {
                file: self.source.clone(),
                field: "terrain.heightmap".into(),
                message: e.to_string(),
            })?
        } else {
            let spec = t.generate.clone().unwrap_or_default();
            crate::heightfield::generate::generate(&spec).map_err(|e| self.generator_error(e))?
        };
        hf.set_origin(t.origin_m);
        Ok(hf)
    }
}

struct Validator<'a> {
    scene: &'a Scene,
}

impl Validator<'_> {
    fn positive(&self, field: &str, x: f32) -> Result<(), SceneError> {
        if x.is_finite() && x > 0.0 {
            Ok(())
        } else {
            Err(self
                .scene
                .invalid(field, format!("{x} is not a positive finite number")))
        }
    }
    fn non_negative(&self, field: &str, x: f32) -> Result<(), SceneError> {
        if x.is_finite() && x >= 0.0 {
            Ok(())
        } else {
            Err(self
                .scene
                .invalid(field, format!("{x} is not a finite number >= 0")))
        }
    }
    fn finite_all(&self, field: &str, xs: &[f32]) -> Result<(), SceneError> {
        match xs.iter().position(|x| !x.is_finite()) {
            None => Ok(()),
            Some(i) => Err(self
                .scene
                .invalid(format!("{field}[{i}]"), format!("{} is not finite", xs[i]))),
        }
    }
}

/// Turns toml's multi-line error into one line: the problem, the table and key it sits in, and
/// the line number.
fn one_line_toml_error(e: &toml::de::Error, text: &str) -> String {
    let message = e.message().replace('\n', " ");
    let message = message.trim().trim_end_matches('.').to_owned();
    let Some(span) = e.span() else {
        return message;
    };
    let start = span.start.min(text.len());
    let line_no = text[..start].matches('\n').count() + 1;
    let lines: Vec<&str> = text.lines().collect();
    let line_idx = line_no - 1;
    let this_line = lines.get(line_idx).copied().unwrap_or("").trim();

    // The field an "unknown field" error names.
    let unknown = message
        .strip_prefix("unknown field `")
        .and_then(|r| r.split('`').next())
        .map(str::to_owned);
    // The table the error sits in: the last header at or above the error's line, except when
    // the error's line is the header of the unknown field itself (`[terain]`), which then is a
    // field of the enclosing table.
    let header_name = |l: &str| -> Option<(String, bool)> {
        if !is_header(l) {
            return None;
        }
        if let Some(name) = l.strip_prefix("[[").and_then(|r| r.split("]]").next()) {
            Some((name.trim().to_owned(), true))
        } else {
            l.strip_prefix('[')
                .and_then(|r| r.split(']').next())
                .map(|n| (n.trim().to_owned(), false))
        }
    };
    let own_header = header_name(this_line).is_some_and(|(name, _)| {
        unknown
            .as_deref()
            .is_some_and(|u| name.rsplit('.').next() == Some(u))
    });
    let header_end = if own_header { line_idx } else { line_idx + 1 };
    let mut table: Option<String> = None;
    let mut table_line = 0;
    let mut counts: std::collections::HashMap<String, usize> = Default::default();
    for (i, l) in lines.iter().enumerate().take(header_end) {
        if let Some((name, array)) = header_name(l.trim()) {
            table_line = i;
            if array {
                let n = counts.entry(name.clone()).or_insert(0);
                table = Some(format!("{name}[{n}]"));
                *n += 1;
            } else {
                table = Some(name);
            }
        }
    }
    let place = match &table {
        Some(t) => format!("[{t}]"),
        None => "the top level".to_owned(),
    };
    if let Some(u) = &unknown {
        // Point at the key's own line when the span covers the whole table.
        let key_line = lines
            .iter()
            .enumerate()
            .skip(if table.is_some() { table_line + 1 } else { 0 })
            .take_while(|(_, l)| !is_header(l.trim()))
            .find(|(_, l)| l.split_once('=').is_some_and(|(k, _)| k.trim() == u))
            .map(|(i, _)| i + 1);
        let line_no = if own_header {
            line_no
        } else {
            key_line.unwrap_or(line_no)
        };
        let (head, expected) = match message.split_once(", expected") {
            Some((h, rest)) => (h.to_owned(), format!("; expected{rest}")),
            None => (message.clone(), String::new()),
        };
        return format!("{head} in {place} (line {line_no}){expected}");
    }
    // The key: on the error's line, or the nearest line above it inside the same table (a
    // value spread over several lines).
    let key = lines[..=line_idx.min(lines.len().saturating_sub(1))]
        .iter()
        .rev()
        .take_while(|l| !is_header(l.trim()))
        .find_map(|l| l.split_once('=').map(|(k, _)| k.trim().to_owned()))
        .filter(|k| !k.is_empty() && !k.starts_with('#'));
    let field = match (&table, key) {
        (Some(t), Some(k)) => format!("{t}.{k}"),
        (None, Some(k)) => k,
        (Some(t), None) => t.clone(),
        (None, None) => return format!("{message} (line {line_no})"),
    };
    format!("{field}: {message} (line {line_no})")
}

/// Whether a (trimmed) line is a table header, `[name]` or `[[name]]`, rather than a line of
/// a multi-line array.
fn is_header(line: &str) -> bool {
    let Some(inner) = line.strip_prefix('[') else {
        return false;
    };
    let inner = inner.strip_prefix('[').unwrap_or(inner);
    let Some((name, _)) = inner.split_once(']') else {
        return false;
    };
    let name = name.trim();
    name.starts_with(|c: char| c.is_ascii_alphabetic() || c == '_' || c == '"' || c == '\'')
        && name
            .chars()
            .all(|c| c.is_ascii_alphanumeric() || "_-. \"'".contains(c))
}
