//! granterra-core: everything of granterra that needs no GPU.
//!
//! - [`heightfield`]: the authoritative CPU heightfield (I/O, sampling, filters, generators,
//!   dirty-rectangle tracking).
//! - [`granular`]: the granular model (tetrahedral granules, objects, Bell et al. contacts) and
//!   the deterministic CPU reference stepper.
//! - [`convert`]: the terrain manager's conversions, heightfield -> granules (staged chunks)
//!   and granules -> heightfield (top-down depth render, Gaussian, splice, border blend).
//! - [`mesh`]: object meshes (OBJ/glTF loading, signed distance field, mass properties) and
//!   the particle shells objects enter a patch as.
//! - [`manager`]: the terrain manager, the lifecycle of patches leased from a fixed pool of
//!   simulations (staging, settling, fade-in, rest, wake, revert, abort with restore).
//! - [`scene`]: the scene TOML schema.
//! - [`world`]: a scene brought to life: objects as rigid bodies on the heightfield, contact
//!   prediction, objects entering and leaving patches, the manager, per-stage timers.
//! - [`metrics`]: per-frame metrics, events and run summaries.

pub mod convert;
pub mod granular;
pub mod heightfield;
pub mod manager;
pub mod mesh;
pub mod metrics;
pub mod scene;
pub mod world;
