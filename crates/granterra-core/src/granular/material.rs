//! Material presets (sand, gravel, rubble) and their resolution into contact parameters.
//!
//! Every parameter is given in the patch's *natural units*: length = particle diameter `d`,
//! mass = one particle's mass `m`, force = one particle's weight `m g0 / s` and time
//! `t0 = sqrt(d s / g0)` (standard gravity `g0 = 9.80665 m/s^2`, particle scale `s` in metres).
//! A material therefore behaves the same at every particle scale (Froude scaling), and the
//! stepper converts it to sim units (diameter 1, particle mass 1, seconds) with
//! [`Material::contact_params`].

use serde::Deserialize;

use super::GranularError;

/// Standard gravity, m/s^2: the unit of force and time of the natural units.
pub const STANDARD_GRAVITY: f32 = 9.806_65;

/// How the tangential (shear) force is computed.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize, serde::Serialize)]
#[serde(rename_all = "lowercase")]
pub enum ShearModel {
    /// Bell et al. 2005: `-min(mu |f_n|, k_t |V_t|) V_t/|V_t|`, a velocity-capped viscous
    /// friction with no memory. Static friction only comes from the interlocking of granules.
    Bell,
    /// Cundall-Strack tangential spring with contact history (as LAMMPS gran/*/history):
    /// `f_t = -k_s xi^(1/2) u_t - k_t V_t`, capped at `mu |f_n|`, where `u_t` is the tangential
    /// displacement accumulated while the contact lasts. Holds slopes at rest.
    Spring,
}

/// Which granular model steps a patch.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Deserialize, serde::Serialize)]
#[serde(rename_all = "lowercase")]
pub enum GranularModel {
    /// The discrete element method (Bell et al. 2005 contacts, explicit substeps at the
    /// contact time): the reference model.
    #[default]
    Dem,
    /// Position-based dynamics (Macklin et al. 2014): contacts and friction as position
    /// constraints solved in a few Jacobi iterations of a few substeps a frame
    /// ([`crate::granular::pbd`]).
    Pbd,
}

/// Named material presets.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize, serde::Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Preset {
    /// Dry quartz sand: friction 0.55, restitution 0.45, rolling resistance 0.05
    /// (docs/dem-model.md, "Presets and their sources").
    Sand,
    /// Gravel: stiffer contacts, friction 0.6, restitution 0.40.
    Gravel,
    /// Rubble (crushed rock): stiffer contacts, friction 0.7, restitution 0.35.
    Rubble,
}

/// A material as written in a scene: a preset and optional overrides of each parameter.
///
/// Parameters are in natural units (see the module documentation). A missing field takes the
/// preset's value; an unknown field is an error.
#[derive(Debug, Clone, Deserialize, serde::Serialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct MaterialSpec {
    /// The preset the overrides apply to (default: `sand`).
    #[serde(default = "default_preset")]
    pub preset: Preset,
    /// Hertzian normal stiffness `k_r` in `f_n = -(k_d xi^(1/2) xi_dot + k_r xi^(3/2))`, in
    /// particle weights per diameter^(3/2) (sand 1e4: one weight gives 0.2% of a diameter of
    /// overlap, fifty weights 3%).
    pub stiffness: Option<f32>,
    /// Normal viscoelastic damping `k_d`, in weights x t0 per diameter^(3/2) at an effective
    /// mass of one particle; a contact of effective mass `m_eff` (particle masses) damps with
    /// `k_d m_eff^(2/5)`, which gives every contact the same restitution (sand 210: 0.45 at an
    /// impact speed of `sqrt(g d)`, gravel 370: 0.40, rubble 440: 0.35; restitution falls
    /// slowly with speed, see docs/dem-model.md).
    pub damping: Option<f32>,
    /// Coulomb friction coefficient `mu` of granule contacts, dimensionless (sand 0.55, gravel
    /// 0.6, rubble 0.7).
    pub friction: Option<f32>,
    /// Tangential viscosity `k_t`, in weights x t0 per diameter: Bell's velocity cap, and the
    /// dashpot of the spring model (sand 50).
    pub shear_viscosity: Option<f32>,
    /// Tangential spring stiffness `k_s` of the spring model (scaled by `xi^(1/2)`), in
    /// weights per diameter^(3/2) (sand 4e3).
    pub shear_stiffness: Option<f32>,
    /// Rolling resistance coefficient `mu_r` (dimensionless, 0 turns it off; every preset
    /// 0.05). The granules' shape already resists rolling, so this only stops creep. With the
    /// spring shear model it is static (Ai et al. 2011, model C): each contact accumulates the
    /// rolling part `w_roll` of the two bodies' relative rotation (twist excluded) into an angle
    /// `theta` and opposes it with the torque `-(k_s xi^(1/2) R*^2 theta + k_roll w_roll)`,
    /// capped at `mu_r R* |f_n|`, where the rolling radius `R*` is `r / 2` between two
    /// particles and `r` against a boundary. With Bell's shear (no history) it is the
    /// velocity-capped `-min(mu_r R* |f_n|, k_roll |w_roll|) w_roll/|w_roll|`.
    pub rolling_friction: Option<f32>,
    /// Rolling viscosity `k_roll`, weights x diameters x t0: the dashpot of the rolling spring,
    /// or the cap of Bell's rolling torque at small relative rotation (sand 10; explicit
    /// stability needs the sum of `k_roll dt` over a body's contacts to stay well under its
    /// inertia).
    pub rolling_viscosity: Option<f32>,
    /// Coulomb friction coefficient of particle-bedrock contacts only, dimensionless. Unset:
    /// the granules' [`friction`](Self::friction) (every preset's bedrock is the granules'
    /// own material).
    pub bedrock_friction: Option<f32>,
    /// Rolling resistance coefficient of particle-bedrock contacts only, dimensionless (0 turns
    /// it off there), the same law as [`rolling_friction`](Self::rolling_friction), with the
    /// same rolling viscosity. Unset: the granules' `rolling_friction`.
    pub bedrock_rolling_friction: Option<f32>,
    /// Coulomb friction coefficient of particle-wall contacts (a laboratory container's
    /// walls), dimensionless. Unset: the granules' [`friction`](Self::friction).
    pub wall_friction: Option<f32>,
    /// Which shear law: `"bell"` or `"spring"` (sand: `spring`, see docs/dem-repose.md).
    pub shear_model: Option<ShearModel>,
    /// Substeps per contact time: the stable step is the contact time (at the reference
    /// overlap) divided by this (default 20; REFERENCES.md advises 20-50).
    pub substeps_per_contact: Option<f32>,
    /// Overlap at which the contact time for the step is evaluated, diameters (default 0.02).
    pub reference_overlap: Option<f32>,
    /// A body whose speed (translational plus rotational, as kinetic energy per mass) stays
    /// under this is resting, in diameters per t0 (default 0.02).
    pub rest_speed: Option<f32>,
    /// How long, in seconds, every body of a patch must rest for the patch to be at rest
    /// (default 0.5 s).
    pub rest_time_s: Option<f32>,
    /// Which model steps the patch: `"dem"` (default) or `"pbd"`.
    pub model: Option<GranularModel>,
    /// Position-based model only: the restitution of a contact's normal velocity, applied in
    /// its velocity pass (sand 0.45, gravel 0.40, rubble 0.35: the DEM presets' restitution
    /// at `sqrt(g d)`). The DEM gets its restitution from `damping`.
    pub restitution: Option<f32>,
    /// Position-based model only: contact iterations per substep (default 3).
    pub iterations: Option<u32>,
    /// Position-based model only: fewest substeps per 20 ms frame (default 2); a frame whose
    /// fastest body would travel more than `max_travel` in a substep takes more.
    pub min_substeps: Option<u32>,
    /// Position-based model only: most substeps per frame (default 64).
    pub max_substeps: Option<u32>,
    /// Position-based model only: largest travel of a body in one substep, diameters
    /// (default 0.4).
    pub max_travel: Option<f32>,
    /// Position-based model only: the over-relaxation of the averaged Jacobi corrections
    /// (Macklin et al. 2014; default 1, no over-relaxation: more leaves a bed at rest jittering).
    pub relaxation: Option<f32>,
    /// Position-based model only: mass scaling of granule-granule contacts, per diameter of
    /// height (the upper granule of a pair is `exp(k dh)` lighter in the position solve, so a
    /// deep bed stands in a few iterations; 0 turns it off; default 2).
    pub mass_scaling: Option<f32>,
    /// Position-based model only: a granule that moved slower than this over each frame
    /// (diameters per `t0`, as `rest_speed`) for `rest_time_s` sleeps while it stays that
    /// slow: at each frame's end it is put back where the frame found it, with no velocity
    /// (the particle sleeping of Macklin et al. 2014), so a bed at rest does not creep by the
    /// solve's residual; 0 turns it off. (default 0.01)
    pub sleep_speed: Option<f32>,
}

fn default_preset() -> Preset {
    Preset::Sand
}

impl Default for MaterialSpec {
    fn default() -> Self {
        Self::preset(Preset::Sand)
    }
}

impl MaterialSpec {
    /// A spec of a preset with no overrides.
    pub fn preset(preset: Preset) -> Self {
        Self {
            preset,
            stiffness: None,
            damping: None,
            friction: None,
            shear_viscosity: None,
            shear_stiffness: None,
            shear_model: None,
            rolling_friction: None,
            rolling_viscosity: None,
            bedrock_friction: None,
            bedrock_rolling_friction: None,
            wall_friction: None,
            substeps_per_contact: None,
            reference_overlap: None,
            rest_speed: None,
            rest_time_s: None,
            model: None,
            restitution: None,
            iterations: None,
            min_substeps: None,
            max_substeps: None,
            max_travel: None,
            relaxation: None,
            mass_scaling: None,
            sleep_speed: None,
        }
    }

    /// Resolves the preset and overrides into a validated [`Material`]. A NaN, infinite or
    /// non-positive parameter is an error naming the field (`material.<field>`).
    pub fn resolve(&self) -> Result<Material, GranularError> {
        let mut m = Material::preset(self.preset);
        let o = |v: Option<f32>, d: f32| v.unwrap_or(d);
        m.stiffness = o(self.stiffness, m.stiffness);
        m.damping = o(self.damping, m.damping);
        m.friction = o(self.friction, m.friction);
        m.shear_viscosity = o(self.shear_viscosity, m.shear_viscosity);
        m.shear_stiffness = o(self.shear_stiffness, m.shear_stiffness);
        m.shear_model = self.shear_model.unwrap_or(m.shear_model);
        m.rolling_friction = o(self.rolling_friction, m.rolling_friction);
        m.rolling_viscosity = o(self.rolling_viscosity, m.rolling_viscosity);
        // The boundaries' coefficients are the granules' unless set.
        m.bedrock_friction = o(self.bedrock_friction, m.friction);
        m.bedrock_rolling_friction = o(self.bedrock_rolling_friction, m.rolling_friction);
        m.wall_friction = o(self.wall_friction, m.friction);
        m.substeps_per_contact = o(self.substeps_per_contact, m.substeps_per_contact);
        m.reference_overlap = o(self.reference_overlap, m.reference_overlap);
        m.rest_speed = o(self.rest_speed, m.rest_speed);
        m.rest_time_s = o(self.rest_time_s, m.rest_time_s);
        m.model = self.model.unwrap_or(m.model);
        let p = &mut m.pbd;
        p.restitution = o(self.restitution, p.restitution);
        p.iterations = self.iterations.unwrap_or(p.iterations);
        p.min_substeps = self.min_substeps.unwrap_or(p.min_substeps);
        p.max_substeps = self.max_substeps.unwrap_or(p.max_substeps);
        p.max_travel = o(self.max_travel, p.max_travel);
        p.relaxation = o(self.relaxation, p.relaxation);
        p.mass_scaling = o(self.mass_scaling, p.mass_scaling);
        p.sleep_speed = o(self.sleep_speed, p.sleep_speed);
        m.validate()?;
        Ok(m)
    }
}

/// A resolved material: every parameter of [`MaterialSpec`], in natural units.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct Material {
    /// See [`MaterialSpec::stiffness`].
    pub stiffness: f32,
    /// See [`MaterialSpec::damping`].
    pub damping: f32,
    /// See [`MaterialSpec::friction`].
    pub friction: f32,
    /// See [`MaterialSpec::shear_viscosity`].
    pub shear_viscosity: f32,
    /// See [`MaterialSpec::shear_stiffness`].
    pub shear_stiffness: f32,
    /// See [`MaterialSpec::shear_model`].
    pub shear_model: ShearModel,
    /// See [`MaterialSpec::rolling_friction`].
    pub rolling_friction: f32,
    /// See [`MaterialSpec::rolling_viscosity`].
    pub rolling_viscosity: f32,
    /// See [`MaterialSpec::bedrock_friction`] (every preset: its `friction`).
    pub bedrock_friction: f32,
    /// See [`MaterialSpec::bedrock_rolling_friction`] (every preset: its `rolling_friction`).
    pub bedrock_rolling_friction: f32,
    /// See [`MaterialSpec::wall_friction`] (every preset: its `friction`).
    pub wall_friction: f32,
    /// See [`MaterialSpec::substeps_per_contact`].
    pub substeps_per_contact: f32,
    /// See [`MaterialSpec::reference_overlap`].
    pub reference_overlap: f32,
    /// See [`MaterialSpec::rest_speed`].
    pub rest_speed: f32,
    /// See [`MaterialSpec::rest_time_s`].
    pub rest_time_s: f32,
    /// Viscous damping of the granules while a freshly placed bed packs (off in every preset;
    /// the heightfield -> granules conversion sets it, see [`SettlingDrag`]).
    pub settling: SettlingDrag,
    /// See [`MaterialSpec::model`].
    pub model: GranularModel,
    /// The position-based model's parameters (used when `model` is [`GranularModel::Pbd`]).
    pub pbd: PbdMaterial,
}

/// The position-based model's parameters of a material (see the `MaterialSpec` fields of the
/// same names); the friction coefficients are the material's own.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct PbdMaterial {
    /// Restitution of the normal velocity.
    pub restitution: f32,
    /// Contact iterations per substep.
    pub iterations: u32,
    /// Fewest substeps per frame.
    pub min_substeps: u32,
    /// Most substeps per frame.
    pub max_substeps: u32,
    /// Largest travel of a body per substep, diameters.
    pub max_travel: f32,
    /// Over-relaxation of the averaged corrections.
    pub relaxation: f32,
    /// Mass scaling per diameter of height.
    pub mass_scaling: f32,
    /// Speed over a frame under which a granule sleeps, diameters per `t0` (0: never).
    pub sleep_speed: f32,
}

impl PbdMaterial {
    /// Contact passes of a substep: its iterations and the velocity pass.
    pub fn passes_per_substep(&self) -> u32 {
        self.iterations + 1
    }
}

/// Global viscous damping of granule velocities and spins while a freshly placed bed packs:
/// the "packing preparation" damping of DEM practice (LAMMPS `fix viscous`, the linear and
/// angular damping of rigid-body engines), applied for the first frames after granules are
/// added and then released linearly to zero, so that the placed bed compacts in place
/// (quasi-statically) instead of dropping and flowing downhill.
///
/// Each substep of frame `k` (counted from 1 after the last granule was added) multiplies
/// every free granule's momentum and angular momentum, after the contact forces' impulse, by
/// `exp(-rate(k) dt)`: the exact solution of `dp/dt = -rate p` over the substep. `rate(k)` is
/// `rate` (in `1 / t0`, natural units; `rate / t0` per second) for `k <= hold_frames`, then
/// falls linearly to 0 over `release_frames` frames. A body of more than four particles (an
/// object) is never damped, nor a frozen one. With `rate == 0` (the default) nothing changes,
/// bit for bit. Under gravity alone a damped granule sinks at most at the terminal speed
/// `1 / rate` diameters per `t0`.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct SettlingDrag {
    /// Damping rate, `1 / t0` (0: off).
    pub rate: f32,
    /// Frames at the full rate after the last granule was added.
    pub hold_frames: u32,
    /// Frames over which the rate then falls linearly to 0.
    pub release_frames: u32,
}

impl SettlingDrag {
    /// No damping.
    pub const OFF: Self = Self {
        rate: 0.0,
        hold_frames: 0,
        release_frames: 0,
    };

    /// Whether the drag never acts.
    pub fn is_off(&self) -> bool {
        self.rate == 0.0 || (self.hold_frames == 0 && self.release_frames == 0)
    }

    /// Frames after the last granule was added during which the drag acts (0 when off): a
    /// bed is not free of it before this many frames.
    pub fn active_frames(&self) -> u32 {
        if self.is_off() {
            0
        } else {
            self.hold_frames.saturating_add(self.release_frames)
        }
    }

    /// The factor on the granules' momenta per substep of `dt` seconds in frame `frame` (1 is
    /// the first frame after the last granule was added; 0 or a released frame gives 1), for
    /// a patch of particle scale `particle_scale_m`. Both backends take the factor from here.
    pub fn factor(&self, frame: u64, dt: f32, particle_scale_m: f32) -> f32 {
        if self.is_off() || frame == 0 {
            return 1.0;
        }
        let hold = u64::from(self.hold_frames);
        let ramp = if frame <= hold {
            1.0
        } else {
            let k = frame - hold;
            let n = u64::from(self.release_frames);
            if k >= n {
                return 1.0;
            }
            1.0 - k as f64 / n as f64
        };
        // rate / t0 per second, t0 = sqrt(s / g0).
        let per_s = f64::from(self.rate)
            * (f64::from(STANDARD_GRAVITY) / f64::from(particle_scale_m)).sqrt();
        (-(per_s * ramp * f64::from(dt))).exp() as f32
    }

    /// Checks that the rate is finite and not negative.
    pub fn validate(&self) -> Result<(), GranularError> {
        if !(self.rate.is_finite() && self.rate >= 0.0) {
            return Err(GranularError::InvalidParameter {
                field: "material.settling.rate".into(),
                value: self.rate,
                reason: "must be finite and not negative",
            });
        }
        Ok(())
    }
}

impl Default for SettlingDrag {
    fn default() -> Self {
        Self::OFF
    }
}

impl Default for Material {
    fn default() -> Self {
        Self::preset(Preset::Sand)
    }
}

impl Material {
    /// The parameters of a preset. Their sources are in docs/dem-model.md ("Presets and their
    /// sources"):
    /// - friction: DEM practice for quartz sand takes 0.4-0.6 (REFERENCES.md); sand takes 0.55.
    ///   Gravel (0.6) and rubble (0.7) take rock-on-rock sliding friction, 0.6-0.85 for most
    ///   rocks (Byerlee 1978, "Friction of rocks").
    /// - restitution (through `damping`, [`crate::granular::kernels::contact_damping`]): sand
    ///   0.45, in the 0.4-0.6 of sand DEM; gravel 0.40 and rubble 0.35 are chosen lower for
    ///   rough rock fragments, without a measurement of their own. Each holds at an impact
    ///   speed of `sqrt(g d)`, whatever the contact's effective mass.
    /// - rolling resistance 0.05 with twist excluded (Ai et al. 2011, model C): clumps resist
    ///   rolling by their shape, so the term only stops creep.
    /// - the bedrock and walls take the granules' coefficients.
    pub fn preset(preset: Preset) -> Self {
        let sand = Self {
            stiffness: 1.0e4,
            damping: 210.0,
            friction: 0.55,
            shear_viscosity: 50.0,
            shear_stiffness: 4.0e3,
            shear_model: ShearModel::Spring,
            rolling_friction: 0.05,
            rolling_viscosity: 10.0,
            bedrock_friction: 0.55,
            bedrock_rolling_friction: 0.05,
            wall_friction: 0.55,
            substeps_per_contact: 20.0,
            reference_overlap: 0.02,
            rest_speed: 0.02,
            rest_time_s: 0.5,
            settling: SettlingDrag::OFF,
            model: GranularModel::Dem,
            pbd: PbdMaterial {
                restitution: 0.45,
                iterations: 3,
                min_substeps: 2,
                max_substeps: 64,
                max_travel: 0.4,
                relaxation: 1.0,
                mass_scaling: 2.0,
                sleep_speed: 0.01,
            },
        };
        // Rock: stiffer, with the friction, the DEM's damping and the position-based model's
        // restitution of each preset.
        let rock = |friction: f32, damping: f32, restitution: f32| Self {
            stiffness: 2.0e4,
            damping,
            friction,
            bedrock_friction: friction,
            wall_friction: friction,
            shear_stiffness: 8.0e3,
            pbd: PbdMaterial {
                restitution,
                ..sand.pbd
            },
            ..sand
        };
        match preset {
            Preset::Sand => sand,
            Preset::Gravel => rock(0.6, 370.0, 0.40),
            Preset::Rubble => rock(0.7, 440.0, 0.35),
        }
    }

    /// Checks that every parameter is finite and positive, naming the first that is not.
    pub fn validate(&self) -> Result<(), GranularError> {
        let fields = [
            ("stiffness", self.stiffness),
            ("damping", self.damping),
            ("friction", self.friction),
            ("bedrock_friction", self.bedrock_friction),
            ("wall_friction", self.wall_friction),
            ("shear_viscosity", self.shear_viscosity),
            ("shear_stiffness", self.shear_stiffness),
            ("substeps_per_contact", self.substeps_per_contact),
            ("reference_overlap", self.reference_overlap),
            ("rest_speed", self.rest_speed),
            ("rest_time_s", self.rest_time_s),
            ("rolling_viscosity", self.rolling_viscosity),
        ];
        for (name, v) in fields {
            if !(v.is_finite() && v > 0.0) {
                return Err(GranularError::InvalidParameter {
                    field: format!("material.{name}"),
                    value: v,
                    reason: "must be positive and finite",
                });
            }
        }
        for (name, v) in [
            ("rolling_friction", self.rolling_friction),
            ("bedrock_rolling_friction", self.bedrock_rolling_friction),
        ] {
            if !(v.is_finite() && v >= 0.0) {
                return Err(GranularError::InvalidParameter {
                    field: format!("material.{name}"),
                    value: v,
                    reason: "must be finite and not negative",
                });
            }
        }
        self.settling.validate()?;
        self.validate_pbd()?;
        if self.reference_overlap >= 0.5 {
            return Err(GranularError::InvalidParameter {
                field: "material.reference_overlap".into(),
                value: self.reference_overlap,
                reason: "must be below half a diameter",
            });
        }
        Ok(())
    }

    fn validate_pbd(&self) -> Result<(), GranularError> {
        let p = &self.pbd;
        let bad = |field: &str, value: f32, reason: &'static str| {
            Err(GranularError::InvalidParameter {
                field: format!("material.{field}"),
                value,
                reason,
            })
        };
        if !(p.restitution.is_finite() && (0.0..=1.0).contains(&p.restitution)) {
            return bad("restitution", p.restitution, "must be between 0 and 1");
        }
        if !(1..=64).contains(&p.iterations) {
            return bad("iterations", p.iterations as f32, "must be 1 to 64");
        }
        if !(1..=1024).contains(&p.min_substeps) {
            return bad("min_substeps", p.min_substeps as f32, "must be 1 to 1024");
        }
        if !(p.min_substeps..=1024).contains(&p.max_substeps) {
            return bad(
                "max_substeps",
                p.max_substeps as f32,
                "must be at least min_substeps and at most 1024",
            );
        }
        if !(p.max_travel.is_finite() && p.max_travel > 0.0 && p.max_travel <= 1.0) {
            return bad(
                "max_travel",
                p.max_travel,
                "must be above 0 and at most 1 diameter",
            );
        }
        if !(p.relaxation.is_finite() && p.relaxation > 0.0 && p.relaxation < 2.0) {
            return bad("relaxation", p.relaxation, "must be above 0 and below 2");
        }
        if !(p.mass_scaling.is_finite() && (0.0..=10.0).contains(&p.mass_scaling)) {
            return bad("mass_scaling", p.mass_scaling, "must be between 0 and 10");
        }
        if !(p.sleep_speed.is_finite() && p.sleep_speed >= 0.0) {
            return bad(
                "sleep_speed",
                p.sleep_speed,
                "must be finite and not negative",
            );
        }
        Ok(())
    }

    /// The contact constants in sim units (diameter 1, particle mass 1, seconds) for a patch of
    /// particle scale `particle_scale_m`, with the substep `dt` (seconds) filled in by the caller.
    pub fn contact_params(&self, particle_scale_m: f32) -> ContactParams {
        let g = STANDARD_GRAVITY / particle_scale_m; // weight of one particle, sim units
        let sg = g.sqrt(); // force x t0 = g * sqrt(1/g)
        ContactParams {
            radius: super::PARTICLE_RADIUS,
            k_r: self.stiffness * g,
            k_d: self.damping * sg,
            k_t: self.shear_viscosity * sg,
            k_s: self.shear_stiffness * g,
            mu: self.friction,
            spring: matches!(self.shear_model, ShearModel::Spring) as u32,
            dt: 0.0,
            mu_roll: self.rolling_friction,
            k_roll: self.rolling_viscosity * sg,
            mu_bed: self.bedrock_friction,
            mu_roll_bed: self.bedrock_rolling_friction,
            mu_wall: self.wall_friction,
        }
    }

    /// The stable substep (seconds) for a patch of scale `particle_scale_m` whose lightest
    /// contact has effective mass `m_eff` (sim units): the linearised Hertz contact time at the
    /// reference overlap, `pi sqrt(m_eff / (1.5 k_r xi_ref^(1/2)))`, over
    /// `substeps_per_contact`.
    pub fn stable_dt(&self, particle_scale_m: f32, m_eff: f32) -> f32 {
        let c = self.contact_params(particle_scale_m);
        let k_eff = 1.5 * c.k_r * self.reference_overlap.sqrt();
        let t_contact = std::f32::consts::PI * (m_eff / k_eff).sqrt();
        t_contact / self.substeps_per_contact
    }

    /// Speed (sim units per second) under which a body rests, at particle scale `s`.
    pub fn rest_speed_sim(&self, particle_scale_m: f32) -> f32 {
        per_t0_to_sim(self.rest_speed, particle_scale_m)
    }

    /// Speed (sim units per second) under which a position-based body counts a slow frame
    /// towards sleeping, at particle scale `s`.
    pub fn sleep_speed_sim(&self, particle_scale_m: f32) -> f32 {
        per_t0_to_sim(self.pbd.sleep_speed, particle_scale_m)
    }
}

/// A speed in diameters per `t0 = sqrt(d / g)` as sim units per second at particle scale
/// `particle_scale_m`.
fn per_t0_to_sim(v: f32, particle_scale_m: f32) -> f32 {
    v * (STANDARD_GRAVITY / particle_scale_m).sqrt()
}

/// Contact constants in sim units, the uniform block of the contact kernel.
///
/// Keep in sync with the GPU backend's uniform of the same name.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, bytemuck::Pod, bytemuck::Zeroable)]
pub struct ContactParams {
    /// Particle radius (0.5).
    pub radius: f32,
    /// Hertzian stiffness `k_r`.
    pub k_r: f32,
    /// Normal damping `k_d`.
    pub k_d: f32,
    /// Tangential viscosity `k_t`.
    pub k_t: f32,
    /// Tangential spring stiffness `k_s` (spring model).
    pub k_s: f32,
    /// Friction coefficient.
    pub mu: f32,
    /// 1 for the spring (history) shear model, 0 for Bell's.
    pub spring: u32,
    /// Substep, seconds.
    pub dt: f32,
    /// Rolling resistance coefficient (0: none).
    pub mu_roll: f32,
    /// Rolling viscosity.
    pub k_roll: f32,
    /// Friction coefficient of particle-bedrock contacts.
    pub mu_bed: f32,
    /// Rolling resistance coefficient of particle-bedrock contacts (0: none there).
    pub mu_roll_bed: f32,
    /// Friction coefficient of particle-wall contacts.
    pub mu_wall: f32,
}

#[cfg(test)]
mod tests {
    use std::path::Path;

    use super::*;
    use crate::scene::Scene;

    fn scene(text: &str) -> Result<Scene, String> {
        Scene::parse(text, Path::new("bedrock.toml"), Path::new(".")).map_err(|e| e.to_string())
    }

    #[test]
    fn boundary_coefficients_default_to_the_granules() {
        let sand = MaterialSpec::default().resolve().unwrap();
        assert_eq!((sand.friction, sand.rolling_friction), (0.55, 0.05));
        for preset in [Preset::Sand, Preset::Gravel, Preset::Rubble] {
            let m = Material::preset(preset);
            assert_eq!(m.bedrock_friction, m.friction, "{preset:?}");
            assert_eq!(m.wall_friction, m.friction, "{preset:?}");
            assert_eq!(m.bedrock_rolling_friction, m.rolling_friction, "{preset:?}");
            assert!(m.rolling_friction <= 0.05, "{preset:?}");
            let c = m.contact_params(0.05);
            assert_eq!(
                (c.mu_bed, c.mu_roll_bed, c.mu_wall),
                (c.mu, c.mu_roll, c.mu),
                "{preset:?}"
            );
        }
        // Overridden particle coefficients carry over to unset boundaries.
        let m = MaterialSpec {
            preset: Preset::Rubble,
            friction: Some(0.25),
            rolling_friction: Some(0.1),
            ..MaterialSpec::default()
        }
        .resolve()
        .unwrap();
        assert_eq!(
            (
                m.bedrock_friction,
                m.bedrock_rolling_friction,
                m.wall_friction
            ),
            (0.25, 0.1, 0.25)
        );
    }

    #[test]
    fn scene_sets_the_bedrock_coefficients_apart_from_the_particles() {
        let s = scene(
            "[material]\nfriction = 0.25\nrolling_friction = 0.1\n\
             bedrock_friction = 1.0\nbedrock_rolling_friction = 0.3\n",
        )
        .unwrap();
        let m = s.material.resolve().unwrap();
        assert_eq!((m.friction, m.rolling_friction), (0.25, 0.1));
        assert_eq!((m.bedrock_friction, m.bedrock_rolling_friction), (1.0, 0.3));
        let c = m.contact_params(0.05);
        assert_eq!(
            (c.mu, c.mu_roll, c.mu_bed, c.mu_roll_bed),
            (0.25, 0.1, 1.0, 0.3)
        );
        // Zero rolling resistance on the bedrock is allowed (it turns it off there).
        let s = scene("[material]\nbedrock_rolling_friction = 0.0\n").unwrap();
        assert_eq!(s.material.resolve().unwrap().bedrock_rolling_friction, 0.0);
    }

    #[test]
    fn bad_bedrock_coefficients_are_refused_by_name() {
        for (text, field) in [
            ("bedrock_friction = nan", "material.bedrock_friction"),
            ("bedrock_friction = -0.5", "material.bedrock_friction"),
            ("bedrock_friction = 0.0", "material.bedrock_friction"),
            ("bedrock_friction = inf", "material.bedrock_friction"),
            ("wall_friction = -1.0", "material.wall_friction"),
            (
                "bedrock_rolling_friction = nan",
                "material.bedrock_rolling_friction",
            ),
            (
                "bedrock_rolling_friction = -0.1",
                "material.bedrock_rolling_friction",
            ),
        ] {
            let msg = scene(&format!("[material]\n{text}\n")).expect_err(text);
            assert!(msg.contains(field), "{text}: {msg}");
            let spec: MaterialSpec = toml::from_str(text).unwrap();
            match spec.resolve() {
                Err(GranularError::InvalidParameter { field: f, .. }) => {
                    assert_eq!(f, field, "{text}")
                }
                other => panic!("{text}: {other:?}"),
            }
        }
        let msg = scene("[material]\nbedrock_fricton = 1.0\n").unwrap_err();
        assert!(msg.contains("unknown field `bedrock_fricton`"), "{msg}");
    }
}
