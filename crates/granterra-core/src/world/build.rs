//! Building a world from a scene ([`World::from_scene`]): the objects' meshes and rigid
//! models, the hand-placed patches and the finest particle scale in use, the manager's
//! settings for the world ([`manager_settings`]) and the checks that refuse what cannot run.

use std::collections::HashMap;
use std::path::PathBuf;
use std::sync::Arc;

use super::{Model, PATH_POINTS, RigidShape, World, WorldError, WorldOptions};
use crate::granular::{GranularBackend, GranularSim, Material};
use crate::heightfield::Heightfield;
use crate::manager::lease::Square;
use crate::manager::{ManagerSettings, TerrainManager};
use crate::mesh::{MeshError, ShellCache, ShellOptions, TriMesh, mass_properties};
use crate::metrics::host_memory_bytes;
use crate::scene::{PatchSpec, Scene};

/// The manager's settings of a world: `base` (the scene's `[manager]`, or
/// [`WorldOptions::manager`]) with what the world decides on top:
/// - the pool sized for `finest_m`, the finest particle scale in use (shrink applied);
/// - the scene's `material`;
/// - a paced world (`realtime`) lets its settle threads run on wall time; an unpaced one
///   drops the wall-time step budget, so that every patch steps every frame
///   (deterministic);
/// - room for `object_particles` particles of objects' shells where `base` reserves fewer.
pub(super) fn manager_settings(
    base: &ManagerSettings,
    material: Material,
    finest_m: f32,
    realtime: bool,
    object_particles: usize,
) -> ManagerSettings {
    let mut s = base.clone();
    s.pool.particle_scale_m = finest_m;
    s.material = material;
    if realtime {
        s.conversion.budget.settle_free_running = true;
    } else {
        s.step.budget.ms = None;
    }
    s.pool.object_reserve_particles = s.pool.object_reserve_particles.max(object_particles);
    s
}

/// The objects' meshes (once per file and scale), their models (once per mesh and density)
/// and the model of each `[[object]]`.
struct Models {
    meshes: Vec<TriMesh>,
    models: Vec<Model>,
    object_model: Vec<usize>,
}

fn load_models(scene: &Scene) -> Result<Models, WorldError> {
    let mut out = Models {
        meshes: Vec::new(),
        models: Vec::new(),
        object_model: Vec::with_capacity(scene.objects.len()),
    };
    let mut mesh_index: HashMap<(PathBuf, u32), usize> = HashMap::new();
    let mut model_index: HashMap<(usize, u32), usize> = HashMap::new();
    for (i, o) in scene.objects.iter().enumerate() {
        let mesh_err = |source| WorldError::Mesh {
            object: i,
            path: o.mesh.clone(),
            source,
        };
        let key = (o.mesh.clone(), o.scale.to_bits());
        let m = match mesh_index.get(&key) {
            Some(&m) => m,
            None => {
                let mesh = TriMesh::load(&o.mesh).map_err(mesh_err)?;
                // An object is a solid: its mass, inertia and particle shell need a closed
                // surface.
                let open_edges = mesh.welded().open_edges();
                if open_edges > 0 {
                    return Err(mesh_err(MeshError::NotClosed { open_edges }));
                }
                out.meshes.push(mesh.transformed(o.scale, [0.0; 3]));
                mesh_index.insert(key, out.meshes.len() - 1);
                out.meshes.len() - 1
            }
        };
        let mkey = (m, o.density_kg_m3.to_bits());
        let model = match model_index.get(&mkey) {
            Some(&k) => k,
            None => {
                let props = mass_properties(&out.meshes[m], o.density_kg_m3).map_err(mesh_err)?;
                let shape = RigidShape::from_mesh(&out.meshes[m], &props);
                out.models.push(Model {
                    mesh: m,
                    density_kg_m3: o.density_kg_m3,
                    path_shape: shape.with_at_most(PATH_POINTS),
                    shape: Arc::new(shape),
                    volume_m3: props.volume_m3 as f32,
                });
                model_index.insert(mkey, out.models.len() - 1);
                out.models.len() - 1
            }
        };
        out.object_model.push(model);
    }
    Ok(out)
}

/// A `[[patch]]` not yet requested: (index, centre, size, scale with shrink applied).
pub(super) type HandPatch = (usize, [f32; 2], f32, Option<f32>);

/// The hand-placed patches and the finest particle scale in use with the field that sets it
/// (the trigger's or a `[[patch]]`'s; shrink applied); refuses a patch larger than
/// `manager.patch_size_m` and a shrink that makes the finest scale too coarse for a patch.
fn hand_patches_and_finest(
    scene: &Scene,
    factor: f32,
    shrink: f32,
) -> Result<(Vec<HandPatch>, f32, String), WorldError> {
    let trigger = &scene.manager.trigger;
    let patch_size_m = scene.manager.settings.pool.patch_size_m;
    let mut finest = trigger.finest_scale();
    let mut finest_field = if trigger.particle_scale_m.is_some() {
        "manager.particle_scale_m".to_owned()
    } else {
        "manager.scale_bands".to_owned()
    };
    let mut hand_patches = Vec::new();
    for (i, p) in scene.patches.iter().enumerate() {
        if p.size_m > patch_size_m {
            return Err(WorldError::Patch {
                index: i,
                field: "size_m",
                reason: format!(
                    "{} m is larger than manager.patch_size_m {} m",
                    p.size_m, patch_size_m
                ),
            });
        }
        if let Some(s) = p.particle_scale_m.filter(|&s| s < finest) {
            finest = s;
            finest_field = format!("patch[{i}].particle_scale_m");
        }
        hand_patches.push((
            i,
            p.center,
            p.size_m,
            p.particle_scale_m.map(|s| s * factor),
        ));
    }
    let finest = finest * factor;
    if !(finest.is_finite() && finest > 0.0 && 2.0 * finest <= patch_size_m) {
        return Err(WorldError::InvalidOption {
            field: "shrink",
            value: f64::from(shrink),
            reason: "grows the particle scale beyond half of manager.patch_size_m",
        });
    }
    Ok((hand_patches, finest, finest_field))
}

/// The most particles of one object's shell at the finest scale, over the models.
fn largest_shell(
    scene: &Scene,
    m: &Models,
    shells: &mut ShellCache,
    finest: f32,
) -> Result<usize, WorldError> {
    let mut largest = 0usize;
    for (k, model) in m.models.iter().enumerate() {
        let object = m.object_model.iter().position(|&o| o == k).unwrap_or(0);
        let shell = shells
            .get_or_build(
                &m.meshes[model.mesh],
                &ShellOptions::new(finest, model.density_kg_m3),
            )
            .map_err(|source| WorldError::Mesh {
                object,
                path: scene.objects[object].mesh.clone(),
                source,
            })?;
        largest = largest.max(shell.len());
    }
    Ok(largest)
}

impl<B: GranularBackend> World<B> {
    /// A world of `scene` over a pool of backends (as many as `[manager] pool_size`).
    pub fn from_scene(
        scene: &Scene,
        pool: Vec<B>,
        options: WorldOptions,
    ) -> Result<World<B>, WorldError> {
        options.validate()?;
        let hf = scene.build_heightfield()?;
        let m = load_models(scene)?;
        let (hand_patches, finest, finest_field) =
            hand_patches_and_finest(scene, options.scale_factor(), options.shrink)?;
        let base = options.manager.as_ref().unwrap_or(&scene.manager.settings);
        let material = scene
            .material
            .resolve()
            .map_err(|e| WorldError::Scene(scene.granular_error(e)))?;
        let settings_with = |object_particles| {
            manager_settings(base, material, finest, options.realtime, object_particles)
        };
        // The pool is checked before the objects' shells are built at the finest scale.
        check_pool_memory(&settings_with(0), finest, finest_field)?;
        let mut shells = ShellCache::new();
        let largest = largest_shell(scene, &m, &mut shells, finest)?;
        let settings = settings_with(largest * options.objects_per_patch);
        let manager = TerrainManager::new(settings, pool)?;
        check_hand_patches(&scene.patches, &hf, &manager)?;

        Ok(World {
            manager,
            hf,
            trigger: scene.manager.trigger.clone(),
            options,
            meshes: m.meshes,
            models: m.models,
            object_model: m.object_model,
            spawns: scene.object_spawns(),
            next_spawn: 0,
            objects: Vec::new(),
            next_object: 0,
            shells,
            hand_patches,
            time_s: 0.0,
            frame: 0,
            events: Vec::new(),
            shell_ms: 0.0,
            paths_predicted: 0,
            scratch: Vec::new(),
        })
    }
}

/// Refuses hand-placed patches that cannot run: a square reaching outside the terrain, or
/// one too close to an earlier one for both to be leased (the lease rules of
/// [`crate::manager::lease`]).
fn check_hand_patches<B: GranularBackend>(
    patches: &[PatchSpec],
    hf: &Heightfield,
    manager: &TerrainManager<B>,
) -> Result<(), WorldError> {
    let (o, e) = (hf.origin(), hf.extent());
    let lease = &manager.settings().lease;
    let cell = hf.cell_size();
    for (i, p) in patches.iter().enumerate() {
        if !super::square_on_heightfield(hf, p.center, 0.5 * p.size_m) {
            return Err(WorldError::Patch {
                index: i,
                field: "center",
                reason: format!(
                    "the {} m square about ({}, {}) reaches outside the terrain \
                     (x {} to {} m, z {} to {} m)",
                    p.size_m,
                    p.center[0],
                    p.center[1],
                    o[0],
                    o[0] + e[0],
                    o[1],
                    o[1] + e[1]
                ),
            });
        }
        let square = Square::new(p.center, p.size_m);
        if let Some(j) = patches[..i].iter().position(|q| {
            lease.squares_conflict(square, Square::new(q.center, q.size_m), Some(cell))
        }) {
            return Err(WorldError::Patch {
                index: i,
                field: "center",
                reason: format!(
                    "its square overlaps patch[{j}]'s (squares grown by the lease margin of \
                     {} m)",
                    lease.margin_on(Some(cell))
                ),
            });
        }
    }
    Ok(())
}

/// Refuses a pool whose simulations, allocated at capacity for the finest scale `scale_m`
/// (set by `field`), need more memory than the machine has: the least the CPU stepper's
/// state takes ([`GranularSim::min_bytes_at_capacity`] of [`ManagerSettings::capacity`],
/// before the objects' shells are reserved; the grid and the neighbour lists come on top),
/// against the physical memory ([`host_memory_bytes`]; no check where unknown).
fn check_pool_memory(
    settings: &ManagerSettings,
    scale_m: f32,
    field: String,
) -> Result<(), WorldError> {
    let Some(have) = host_memory_bytes() else {
        return Ok(());
    };
    let (bodies, particles) = settings.capacity();
    let pool_size = settings.pool.size;
    let need = GranularSim::min_bytes_at_capacity(bodies, particles) as f64 * pool_size as f64;
    if need <= have as f64 {
        return Ok(());
    }
    const GIB: f64 = 1024.0 * 1024.0 * 1024.0;
    Err(WorldError::PoolMemory {
        field,
        scale_m,
        particles,
        pool_size,
        need_gib: need / GIB,
        have_gib: have as f64 / GIB,
    })
}
