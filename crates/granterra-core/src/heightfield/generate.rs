//! Seeded terrain generators: fBm, dunes, ridged multifractal, slope and flat.
//!
//! [`generate`] turns a [`GeneratorSpec`] (the scene's `[terrain.generate]` table) into a
//! [`Heightfield`]. Everything is a function of the spec alone: the noise lattice is hashed
//! with a splitmix64 finaliser from the seed and integer coordinates, the per-octave offsets
//! come from a seeded [`SplitMix64`], and per-sample arithmetic uses only `+ - * /`, `floor`
//! and `abs` in `f64` (no `sin`, `pow` or other library calls whose last bit may vary between
//! platforms), so one spec gives bit-identical heights on every run and machine.
//!
//! ```toml
//! [terrain.generate]
//! kind = "dunes"          # "fbm" | "dunes" | "ridges" | "slope" | "flat"
//! size = [256, 256]
//! seed = 7
//! amplitude_m = 6.0
//! wavelength_m = 48.0
//! direction_deg = 30.0
//! ```

use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use super::{Heightfield, HeightfieldError, size_problem};

/// Which terrain a [`GeneratorSpec`] makes.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum GeneratorKind {
    /// Fractional Brownian motion: `octaves` layers of noise, each `lacunarity` times finer and
    /// `gain` times weaker; heights span about `base_m ..= base_m + amplitude_m`.
    #[default]
    Fbm,
    /// Transverse dunes: ridges across `direction_deg` (the wind) with a long gentle stoss side
    /// and a steep slip face downwind (`slip_fraction` of each `wavelength_m`), crests that
    /// meander and vary in height, and `noise_m` of fBm on top.
    Dunes,
    /// Ridged multifractal (Musgrave): sharp crests where the noise crosses zero, finer ridges
    /// weighted by the coarser ones; heights span `base_m ..= base_m + amplitude_m`.
    Ridges,
    /// A plane descending at `angle_deg` towards `direction_deg`, lowest point at `base_m`,
    /// with `noise_m` of fBm on top.
    Slope,
    /// `base_m` everywhere (plus `noise_m` of fBm when set).
    Flat,
}

/// The lattice noise underlying every generator.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum NoiseKind {
    /// Random values at lattice points, quintic interpolation (blobby).
    Value,
    /// Random gradients at lattice points, quintic interpolation (Perlin; fewer grid
    /// artefacts).
    #[default]
    Gradient,
}

/// A terrain generator and its parameters. Every field has a default; fields that do not
/// apply to the chosen `kind` are ignored. Unknown fields are refused when deserialising.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct GeneratorSpec {
    /// Which generator (default: `"fbm"`).
    pub kind: GeneratorKind,
    /// Samples `[along x, along z]`, each 2..=65536 (default: `[512, 512]`).
    pub size: [usize; 2],
    /// Distance between samples, metres, > 0 (default: 1.0).
    pub cell_size_m: f32,
    /// Seed of all randomness; the same spec and seed give bit-identical heights
    /// (default: 0).
    pub seed: u64,
    /// Height scale, metres, >= 0: the relief of fBm and ridges, the crest height of dunes
    /// (default: 8.0). Unused by slope and flat.
    pub amplitude_m: f32,
    /// Height added everywhere, metres (default: 0.0).
    pub base_m: f32,
    /// Horizontal scale, metres, > 0: the largest noise feature of fBm and ridges, the crest
    /// spacing of dunes (default: 64.0).
    pub wavelength_m: f32,
    /// Noise layers, 1..=16 (default: 6).
    pub octaves: u32,
    /// Frequency ratio between successive octaves, 1..=8 (default: 2.0).
    pub lacunarity: f32,
    /// Amplitude ratio between successive octaves, in (0, 1] (default: 0.5).
    pub gain: f32,
    /// Lattice noise used (default: `"gradient"`).
    pub noise: NoiseKind,
    /// Dunes: wind direction; slope: downhill direction. Degrees from +x towards +z
    /// (default: 0.0).
    pub direction_deg: f32,
    /// Dunes: fraction of each wavelength taken by the steep slip face, in [0.05, 0.95]
    /// (default: 0.3; with the default amplitude and wavelength the slip face peaks near the
    /// angle of repose of dry sand, about 32 degrees).
    pub slip_fraction: f32,
    /// Dunes: how far crests wander, in wavelengths, >= 0 (default: 0.3).
    pub meander: f32,
    /// Slope: angle of the plane, degrees, in [0, 89] (default: 20.0).
    pub angle_deg: f32,
    /// Ridges: Musgrave's offset, the crest sharpness, in (0, 2] (default: 1.0).
    pub ridge_offset: f32,
    /// Amplitude of fBm added on top (metres, >= 0) for dunes, slope and flat; `None` means
    /// `0.1 * amplitude_m` for dunes and 0 for slope and flat (default: `None`). Ignored by
    /// fBm and ridges.
    pub noise_m: Option<f32>,
}

impl Default for GeneratorSpec {
    fn default() -> Self {
        Self {
            kind: GeneratorKind::Fbm,
            size: [512, 512],
            cell_size_m: 1.0,
            seed: 0,
            amplitude_m: 8.0,
            base_m: 0.0,
            wavelength_m: 64.0,
            octaves: 6,
            lacunarity: 2.0,
            gain: 0.5,
            noise: NoiseKind::Gradient,
            direction_deg: 0.0,
            slip_fraction: 0.3,
            meander: 0.3,
            angle_deg: 20.0,
            ridge_offset: 1.0,
            noise_m: None,
        }
    }
}

impl GeneratorSpec {
    /// A spec of `kind` with every other field at its default.
    pub fn new(kind: GeneratorKind) -> Self {
        Self {
            kind,
            ..Self::default()
        }
    }

    /// Checks every field, naming the first one out of range.
    pub fn validate(&self) -> Result<(), HeightfieldError> {
        fn bad(field: &'static str, reason: String) -> Result<(), HeightfieldError> {
            Err(HeightfieldError::InvalidOption { field, reason })
        }
        let [w, d] = self.size;
        if let Some(reason) = size_problem(w as u64, d as u64) {
            return bad("size", format!("[{w}, {d}]: {reason}"));
        }
        let checks: [(&'static str, f32, bool, &str); 11] = [
            (
                "cell_size_m",
                self.cell_size_m,
                self.cell_size_m > 0.0,
                "must be > 0",
            ),
            (
                "amplitude_m",
                self.amplitude_m,
                self.amplitude_m >= 0.0,
                "must be >= 0",
            ),
            ("base_m", self.base_m, true, ""),
            (
                "wavelength_m",
                self.wavelength_m,
                self.wavelength_m > 0.0,
                "must be > 0",
            ),
            (
                "lacunarity",
                self.lacunarity,
                (1.0..=8.0).contains(&self.lacunarity),
                "must lie in [1, 8]",
            ),
            (
                "gain",
                self.gain,
                self.gain > 0.0 && self.gain <= 1.0,
                "must lie in (0, 1]",
            ),
            ("direction_deg", self.direction_deg, true, ""),
            (
                "slip_fraction",
                self.slip_fraction,
                (0.05..=0.95).contains(&self.slip_fraction),
                "must lie in [0.05, 0.95]",
            ),
            ("meander", self.meander, self.meander >= 0.0, "must be >= 0"),
            (
                "angle_deg",
                self.angle_deg,
                (0.0..=89.0).contains(&self.angle_deg),
                "must lie in [0, 89]",
            ),
            (
                "ridge_offset",
                self.ridge_offset,
                self.ridge_offset > 0.0 && self.ridge_offset <= 2.0,
                "must lie in (0, 2]",
            ),
        ];
        for (field, v, ok, why) in checks {
            if !v.is_finite() {
                return bad(field, format!("{v} is not a finite number"));
            }
            if !ok {
                return bad(field, format!("{v} {why}"));
            }
        }
        if !(1..=16).contains(&self.octaves) {
            return bad("octaves", format!("{} must lie in 1..=16", self.octaves));
        }
        if let Some(n) = self.noise_m
            && !(n.is_finite() && n >= 0.0)
        {
            return bad("noise_m", format!("{n} must be a finite number >= 0"));
        }
        Ok(())
    }
}

/// Generates the terrain a spec describes (origin at `[0, 0]`). Refuses out-of-range fields
/// with [`HeightfieldError::InvalidOption`] naming the field.
pub fn generate(spec: &GeneratorSpec) -> Result<Heightfield, HeightfieldError> {
    spec.validate()?;
    let [w, d] = spec.size;
    let cell = f64::from(spec.cell_size_m);
    let fbm = Fbm::new(spec, 0);
    let extra = Fbm::new(
        &GeneratorSpec {
            octaves: spec.octaves.min(4),
            ..spec.clone()
        },
        1,
    );
    let amp = f64::from(spec.amplitude_m);
    let base = f64::from(spec.base_m);
    let lambda = f64::from(spec.wavelength_m);
    let noise_m = f64::from(spec.noise_m.unwrap_or(match spec.kind {
        GeneratorKind::Dunes => 0.1 * spec.amplitude_m,
        _ => 0.0,
    }));
    let (dir_s, dir_c) = f64::from(spec.direction_deg).to_radians().sin_cos();
    let tan = f64::from(spec.angle_deg).to_radians().tan();
    // Slope: the largest downhill coordinate over the grid's corners sits at `base_m`.
    let (ex, ez) = ((w - 1) as f64 * cell, (d - 1) as f64 * cell);
    let dmax = [0.0, ex * dir_c, ez * dir_s, ex * dir_c + ez * dir_s]
        .into_iter()
        .fold(f64::MIN, f64::max);
    let kind = spec.kind;
    let slip = f64::from(spec.slip_fraction);
    let meander = f64::from(spec.meander);
    let offset = f64::from(spec.ridge_offset);

    let mut data = vec![0.0f32; w * d];
    data.par_chunks_mut(w).enumerate().for_each(|(iz, row)| {
        let z = iz as f64 * cell;
        for (ix, out) in row.iter_mut().enumerate() {
            let x = ix as f64 * cell;
            let (u, v) = (x / lambda, z / lambda);
            let h = match kind {
                GeneratorKind::Fbm => base + amp * (0.5 + 0.5 * fbm.sample(u, v)),
                GeneratorKind::Ridges => base + amp * fbm.ridged(u, v, offset),
                GeneratorKind::Dunes => {
                    // Along-wind and across-wind coordinates, in wavelengths.
                    let a = u * dir_c + v * dir_s;
                    let c = -u * dir_s + v * dir_c;
                    let bend = meander * extra.noise(0.35 * a, 0.35 * c, 0);
                    let crest = 0.8 + 0.2 * extra.noise(0.15 * a, 0.5 * c, 1);
                    let p = a + bend;
                    let phase = p - p.floor();
                    let profile = if phase < 1.0 - slip {
                        smoothstep(phase / (1.0 - slip))
                    } else {
                        1.0 - smoothstep((phase - (1.0 - slip)) / slip)
                    };
                    base + amp * crest * profile + noise_m * extra.sample(2.0 * u, 2.0 * v)
                }
                GeneratorKind::Slope => {
                    base + tan * (dmax - (x * dir_c + z * dir_s)) + noise_m * extra.sample(u, v)
                }
                GeneratorKind::Flat => base + noise_m * extra.sample(u, v),
            };
            *out = h as f32;
        }
    });
    Heightfield::from_vec(w, d, spec.cell_size_m, data)
}

fn smoothstep(t: f64) -> f64 {
    let t = t.clamp(0.0, 1.0);
    t * t * (3.0 - 2.0 * t)
}

fn quintic(t: f64) -> f64 {
    t * t * t * (t * (t * 6.0 - 15.0) + 10.0)
}

/// Sebastiano Vigna's splitmix64: a tiny, fast, well-mixed 64-bit generator.
#[derive(Debug, Clone)]
pub struct SplitMix64 {
    state: u64,
}

impl SplitMix64 {
    /// A generator starting from `seed`.
    pub fn new(seed: u64) -> Self {
        Self { state: seed }
    }
    /// The next 64 random bits.
    pub fn next_u64(&mut self) -> u64 {
        self.state = self.state.wrapping_add(0x9E37_79B9_7F4A_7C15);
        mix64(self.state)
    }
    /// A uniform number in `[0, 1)` with 53 random bits.
    pub fn next_f64(&mut self) -> f64 {
        (self.next_u64() >> 11) as f64 * (1.0 / (1u64 << 53) as f64)
    }
}

/// splitmix64's output finaliser.
#[inline]
fn mix64(mut z: u64) -> u64 {
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// Hash of a lattice point under a per-octave seed.
#[inline]
fn lattice_hash(seed: u64, ix: i64, iz: i64) -> u64 {
    mix64(
        seed ^ (ix as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15)
            ^ (iz as u64).wrapping_mul(0xC2B2_AE3D_27D4_EB4F),
    )
}

const S: f64 = std::f64::consts::FRAC_1_SQRT_2;
const GRADIENTS: [[f64; 2]; 8] = [
    [1.0, 0.0],
    [-1.0, 0.0],
    [0.0, 1.0],
    [0.0, -1.0],
    [S, S],
    [-S, S],
    [S, -S],
    [-S, -S],
];

/// Octave layering of lattice noise with per-octave seeds and offsets.
struct Fbm {
    kind: NoiseKind,
    seeds: Vec<u64>,
    offsets: Vec<[f64; 2]>,
    /// Octaves summed by `sample` and `ridged`; `noise` may address streams 0 and 1 always.
    octaves: usize,
    lacunarity: f64,
    gain: f64,
}

impl Fbm {
    fn new(spec: &GeneratorSpec, stream: u64) -> Self {
        let mut rng = SplitMix64::new(spec.seed ^ stream.wrapping_mul(0xD1B5_4A32_D192_ED03));
        let n = spec.octaves as usize;
        let mut seeds = Vec::with_capacity(n.max(2));
        let mut offsets = Vec::with_capacity(n.max(2));
        for _ in 0..n.max(2) {
            seeds.push(rng.next_u64());
            offsets.push([rng.next_f64() * 4096.0, rng.next_f64() * 4096.0]);
        }
        Self {
            kind: spec.noise,
            seeds,
            offsets,
            octaves: n,
            lacunarity: f64::from(spec.lacunarity),
            gain: f64::from(spec.gain),
        }
    }

    /// One layer of lattice noise in about [-1, 1], layer `o`'s seed and offset.
    #[inline]
    fn noise(&self, x: f64, z: f64, o: usize) -> f64 {
        let seed = self.seeds[o];
        let x = x + self.offsets[o][0];
        let z = z + self.offsets[o][1];
        let (fx, fz) = (x.floor(), z.floor());
        let (ix, iz) = (fx as i64, fz as i64);
        let (tx, tz) = (x - fx, z - fz);
        let (sx, sz) = (quintic(tx), quintic(tz));
        let corner = |dx: i64, dz: i64| -> f64 {
            let h = lattice_hash(seed, ix + dx, iz + dz);
            match self.kind {
                NoiseKind::Value => (h >> 11) as f64 * (2.0 / (1u64 << 53) as f64) - 1.0,
                NoiseKind::Gradient => {
                    let g = GRADIENTS[(h >> 61) as usize];
                    // sqrt(2) scales Perlin's +-sqrt(1/2) range to about +-1.
                    std::f64::consts::SQRT_2 * (g[0] * (tx - dx as f64) + g[1] * (tz - dz as f64))
                }
            }
        };
        let a = corner(0, 0) + (corner(1, 0) - corner(0, 0)) * sx;
        let b = corner(0, 1) + (corner(1, 1) - corner(0, 1)) * sx;
        a + (b - a) * sz
    }

    /// fBm in about [-1, 1]: the amplitude-weighted mean of the octaves.
    fn sample(&self, x: f64, z: f64) -> f64 {
        let (mut x, mut z) = (x, z);
        let (mut a, mut sum, mut norm) = (1.0, 0.0, 0.0);
        for o in 0..self.octaves {
            sum += a * self.noise(x, z, o);
            norm += a;
            (x, z) = self.next_octave(x, z);
            a *= self.gain;
        }
        sum / norm
    }

    /// Coordinates of the next octave: scaled by the lacunarity and rotated by
    /// atan(3/4) (about 36.9 degrees, cosine 0.8, sine 0.6) so the lattices of successive
    /// octaves do not line up into visible axis-aligned streaks.
    #[inline]
    fn next_octave(&self, x: f64, z: f64) -> (f64, f64) {
        let l = self.lacunarity;
        (l * (0.8 * x - 0.6 * z), l * (0.6 * x + 0.8 * z))
    }

    /// Musgrave's ridged multifractal, normalised to [0, 1].
    fn ridged(&self, x: f64, z: f64, offset: f64) -> f64 {
        let (mut x, mut z) = (x, z);
        let (mut a, mut weight) = (1.0, 1.0f64);
        let (mut sum, mut norm) = (0.0, 0.0);
        for o in 0..self.octaves {
            let mut s = offset - self.noise(x, z, o).abs();
            s *= s;
            s *= weight;
            // Finer ridges grow only on the crests of coarser ones.
            weight = (s * 2.0).clamp(0.0, 1.0);
            sum += a * s;
            norm += a * offset * offset;
            (x, z) = self.next_octave(x, z);
            a *= self.gain;
        }
        (sum / norm).clamp(0.0, 1.0)
    }
}
