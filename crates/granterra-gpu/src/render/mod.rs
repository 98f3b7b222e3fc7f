//! Rendering the whole: the clipmap terrain, particle patches as sphere impostors and object
//! meshes, composited one of two ways ([`Compositing`]).
//!
//! # Use
//!
//! ```text
//! let mut clipmap = ClipmapRenderer::new(&ctx, &hf, &ClipmapOptions::default())?;
//! let mut scene = SceneRenderer::new(&ctx, &clipmap, &RendererOptions::default())?;
//! let barrel = scene.add_mesh(&ctx, &mesh, [0.35, 0.16, 0.08])?;          // once per mesh
//! // every frame:
//! clipmap.update(&ctx, &mut hf, &camera, aspect);                          // camera, sun, fog
//! let stats = scene.prepare(&ctx, &clipmap, &patches, &objects)?;        // uploads, mask
//! scene.render(&mut encoder, &clipmap, color_view, depth_view);            // all passes
//! ctx.queue.submit([encoder.finish()]);
//! ```
//!
//! - [`SceneRenderer::new`]`(ctx, &ClipmapRenderer, &RendererOptions) -> Result<SceneRenderer,
//!   GpuError>`: pipelines for the clipmap's colour and depth formats; the particle and mesh
//!   passes share the clipmap's `Globals` (camera, sun, ambient, fog) and shadow map, so call
//!   [`ClipmapRenderer::update`] first each frame.
//! - [`SceneRenderer::add_mesh`]`(ctx, &TriMesh, colour) -> Result<MeshId, GpuError>`: uploads
//!   a [`TriMesh`] once.
//! - [`SceneRenderer::prepare`]`(ctx, &ClipmapRenderer, &[PatchDraw], &[ObjectDraw]) ->
//!   Result<FrameStats, GpuError>`: per frame, writes each patch's positions into its slot's
//!   buffer (allocated once per slot at capacity: [`RendererOptions::slot_capacity`], grown
//!   only when a patch holds more), its origin, scale and alpha, the object transforms, and the
//!   terrain mask.
//! - [`SceneRenderer::render`]`(&mut encoder, &ClipmapRenderer, color, depth)`: records every
//!   pass into the targets (an [`crate::OffscreenTarget`] or a window surface's view with a
//!   depth texture of the same size).
//!
//! A patch ([`PatchDraw`]) is keyed by a stable `key` (the manager's `PatchId.0`): it keeps its
//! slot from frame to frame and gives it up on the first frame it is not passed. Positions are
//! sim units (`world = origin_m + particle_scale_m * sim`, a particle's world diameter is the
//! scale), either from the CPU ([`ParticleSource::Cpu`]) or a GPU buffer of `vec4<f32>` (xyz
//! position, w body id), the layout of the DEM backend's `Positions` buffer
//! ([`ParticleSource::Gpu`] with [`crate::dem::GpuDemSim::positions_buffer`]), so that
//! backend need not read back. Objects inside a patch are
//! drawn as their meshes: pass a world `PatchView`'s granules only (`positions[..len -
//! object_particles]`, the same range of `body_ids`).
//!
//! The screenshots docs/composite-paper.png and docs/composite-masked.png come from
//! `cargo test -p granterra-gpu --test render_docs -- --ignored`.
//!
//! # Compositing
//!
//! - [`Compositing::Paper`] (Longmore et al. 2014, section 5.1): the terrain; the depth buffer
//!   cleared; the particles (and objects) drawn over it, alpha-blended by the patch's fade-in
//!   alpha, so granules below the terrain's surface show too and fade in without popping; the
//!   terrain drawn again, depth-tested against the particles, so that particles the terrain
//!   should hide are hidden.
//! - [`Compositing::Masked`]: the terrain shader discards its fragments inside the rectangles of
//!   live patches (alpha 1; a patch still fading in is not masked), then the particles and
//!   objects are drawn once, depth-tested against the terrain. Under a live patch only
//!   granules show; around it only terrain.

use glam::{Mat4, Vec3};
use granterra_core::mesh::TriMesh;
use wgpu::util::DeviceExt;

use crate::clipmap::ClipmapRenderer;
use crate::clipmap::renderer::MAX_MASK_RECTS;
use crate::{GpuContext, GpuError};

/// How terrain and particles are composited.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Compositing {
    /// The paper's: terrain, clear depth, particles (blended by the fade-in), terrain again.
    Paper,
    /// Terrain cut away under live patches, particles drawn once with the terrain's depth.
    #[default]
    Masked,
}

impl std::str::FromStr for Compositing {
    type Err = GpuError;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s {
            "paper" => Ok(Self::Paper),
            "masked" => Ok(Self::Masked),
            other => Err(GpuError::InvalidOption {
                field: "compositing",
                value: other.to_string(),
                reason: "must be `paper` or `masked`",
            }),
        }
    }
}

/// Options of a [`SceneRenderer`]. Every field has a documented default.
#[derive(Debug, Clone)]
pub struct RendererOptions {
    /// The compositing (default: [`Compositing::Masked`]).
    pub compositing: Compositing,
    /// Patches drawn at once, 1..=16 (default: 16, the terrain mask's rectangle count).
    pub max_patches: usize,
    /// Particles each patch slot's buffer holds when first made; a patch with more grows its
    /// slot once (default: 0, sized by the first patch drawn in the slot).
    pub slot_capacity: usize,
    /// Objects drawn at once, 1..=65536 (default: 1024).
    pub max_objects: usize,
    /// Per-granule brightness variation by body id, 0..=1: albedo times `1 +- variation`
    /// (default: 0.12).
    pub granule_variation: f32,
}

impl Default for RendererOptions {
    fn default() -> Self {
        Self {
            compositing: Compositing::Masked,
            max_patches: MAX_MASK_RECTS,
            slot_capacity: 0,
            max_objects: 1024,
            granule_variation: 0.12,
        }
    }
}

impl RendererOptions {
    /// Checks every field, naming the first one out of range.
    pub fn validate(&self) -> Result<(), GpuError> {
        if !(1..=MAX_MASK_RECTS).contains(&self.max_patches) {
            return Err(GpuError::InvalidOption {
                field: "RendererOptions::max_patches",
                value: self.max_patches.to_string(),
                reason: "must be between 1 and 16",
            });
        }
        if !(1..=65536).contains(&self.max_objects) {
            return Err(GpuError::InvalidOption {
                field: "RendererOptions::max_objects",
                value: self.max_objects.to_string(),
                reason: "must be between 1 and 65536",
            });
        }
        if !(0.0..=1.0).contains(&self.granule_variation) {
            return Err(GpuError::InvalidOption {
                field: "RendererOptions::granule_variation",
                value: self.granule_variation.to_string(),
                reason: "must be between 0 and 1",
            });
        }
        Ok(())
    }
}

/// Where a patch's particle positions come from.
#[derive(Debug, Clone, Copy)]
pub enum ParticleSource<'a> {
    /// Positions (sim units) from the CPU, uploaded this frame, with one body id per particle
    /// (granule colour variation); an empty `body_ids` takes particle index / 4 (the granules
    /// of four particles of a converted patch).
    Cpu {
        /// Sim positions.
        positions: &'a [[f32; 3]],
        /// Body id per particle, or empty.
        body_ids: &'a [u32],
    },
    /// A GPU buffer of `vec4<f32>` per particle (xyz: sim position, w: body id as a float),
    /// the layout of the DEM backend's `Positions` buffer, read in place: the first `count`
    /// entries are drawn. It needs `STORAGE` usage.
    Gpu {
        /// The buffer.
        buffer: &'a wgpu::Buffer,
        /// Particles to draw.
        count: u32,
    },
}

/// One particle patch to draw this frame.
#[derive(Debug, Clone, Copy)]
pub struct PatchDraw<'a> {
    /// Stable identity of the patch (the manager's `PatchId.0`): the same key keeps its slot.
    pub key: u64,
    /// World position of the sim origin, metres.
    pub origin_m: Vec3,
    /// Particle scale: metres per sim unit, a particle's world diameter.
    pub particle_scale_m: f32,
    /// Fade-in, 0..=1: 0 draws nothing, 1 draws the particles opaque (and, under
    /// [`Compositing::Masked`], cuts the terrain away under the patch's rectangle).
    pub alpha: f32,
    /// Lower world (x, z) corner of the patch's terrain rectangle, metres.
    pub rect_min_m: [f32; 2],
    /// Upper world (x, z) corner of the patch's terrain rectangle, metres.
    pub rect_max_m: [f32; 2],
    /// The particles.
    pub particles: ParticleSource<'a>,
}

/// A mesh uploaded by [`SceneRenderer::add_mesh`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct MeshId(pub usize);

/// One object to draw this frame: a mesh and its world transform (metres).
#[derive(Debug, Clone, Copy)]
pub struct ObjectDraw {
    /// The mesh.
    pub mesh: MeshId,
    /// Model-to-world transform.
    pub transform: Mat4,
}

/// What one [`SceneRenderer::prepare`] set up.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize)]
pub struct FrameStats {
    /// Patches drawn (alpha above 0 and some particles).
    pub patches_drawn: u32,
    /// Particles drawn.
    pub particles_drawn: u64,
    /// Terrain rectangles masked (live patches under [`Compositing::Masked`]).
    pub masked_rects: u32,
    /// Objects drawn.
    pub objects_drawn: u32,
    /// Bytes written to GPU buffers this frame (positions, uniforms, transforms).
    pub upload_bytes: u64,
    /// Bytes of GPU buffers this renderer holds (slots, meshes, uniforms).
    pub gpu_bytes: u64,
}

/// Keep in sync with `PatchParams` in particles.wgsl.
#[repr(C)]
#[derive(Debug, Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
struct PatchGpu {
    origin_scale: [f32; 4],
    params: [f32; 4],
}

/// Keep in sync with `ObjectParams` in mesh.wgsl.
#[repr(C)]
#[derive(Debug, Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
struct ObjectGpu {
    model: [[f32; 4]; 4],
    colour: [f32; 4],
}

/// Bytes of one particle in a slot buffer (`vec4<f32>`).
const PARTICLE_BYTES: u64 = 16;

#[derive(Debug)]
struct Slot {
    key: Option<u64>,
    /// The slot's own buffer and its capacity in particles.
    own: Option<(wgpu::Buffer, usize)>,
    /// The bind group and the buffer it binds.
    bound: Option<(wgpu::Buffer, wgpu::BindGroup)>,
}

#[derive(Debug, Clone, Copy)]
struct PatchDrawCmd {
    slot: usize,
    /// Index of the patch's uniforms in the frame's uniform buffer.
    uniform: usize,
    count: u32,
}

#[derive(Debug)]
struct MeshGpu {
    vertices: wgpu::Buffer,
    indices: wgpu::Buffer,
    index_count: u32,
    colour: [f32; 3],
}

#[derive(Debug, Clone, Copy)]
struct ObjectDrawCmd {
    mesh: usize,
    instance: u32,
}

/// Draws particle patches and object meshes with a [`ClipmapRenderer`]'s terrain, composited
/// as [`RendererOptions::compositing`] says (see the [module docs](self)).
#[derive(Debug)]
pub struct SceneRenderer {
    options: RendererOptions,
    patch_layout: wgpu::BindGroupLayout,
    patch_uniforms: wgpu::Buffer,
    patch_stride: u64,
    particle_pipeline: wgpu::RenderPipeline,
    objects_buffer: wgpu::Buffer,
    objects_group: wgpu::BindGroup,
    mesh_pipeline: wgpu::RenderPipeline,
    slots: Vec<Slot>,
    meshes: Vec<MeshGpu>,
    patch_cmds: Vec<PatchDrawCmd>,
    object_cmds: Vec<ObjectDrawCmd>,
    scratch_particles: Vec<[f32; 4]>,
    scratch_objects: Vec<ObjectGpu>,
    mask: Vec<[f32; 4]>,
    stats: FrameStats,
}

fn invalid(field: &'static str, value: impl std::fmt::Display, reason: &'static str) -> GpuError {
    GpuError::InvalidOption {
        field,
        value: value.to_string(),
        reason,
    }
}

impl SceneRenderer {
    /// Builds the particle and mesh pipelines for `clipmap`'s target formats and bindings.
    pub fn new(
        ctx: &GpuContext,
        clipmap: &ClipmapRenderer,
        options: &RendererOptions,
    ) -> Result<Self, GpuError> {
        options.validate()?;
        let device = &ctx.device;
        let scope = device.push_error_scope(wgpu::ErrorFilter::Validation);
        let (layout0, _) = clipmap.group0();
        let (layout1, _) = clipmap.group1();
        let color_format = clipmap.options().color_format;
        let depth_format = clipmap.options().depth_format;

        let align = u64::from(device.limits().min_uniform_buffer_offset_alignment);
        let patch_stride = (std::mem::size_of::<PatchGpu>() as u64).div_ceil(align) * align;
        let patch_uniforms = device.create_buffer(&wgpu::BufferDescriptor {
            label: Some("render patch uniforms"),
            size: patch_stride * options.max_patches as u64,
            usage: wgpu::BufferUsages::UNIFORM | wgpu::BufferUsages::COPY_DST,
            mapped_at_creation: false,
        });
        let patch_layout = device.create_bind_group_layout(&wgpu::BindGroupLayoutDescriptor {
            label: Some("render patch"),
            entries: &[
                wgpu::BindGroupLayoutEntry {
                    binding: 0,
                    visibility: wgpu::ShaderStages::VERTEX_FRAGMENT,
                    ty: wgpu::BindingType::Buffer {
                        ty: wgpu::BufferBindingType::Uniform,
                        has_dynamic_offset: true,
                        min_binding_size: wgpu::BufferSize::new(
                            std::mem::size_of::<PatchGpu>() as u64
                        ),
                    },
                    count: None,
                },
                wgpu::BindGroupLayoutEntry {
                    binding: 1,
                    visibility: wgpu::ShaderStages::VERTEX,
                    ty: wgpu::BindingType::Buffer {
                        ty: wgpu::BufferBindingType::Storage { read_only: true },
                        has_dynamic_offset: false,
                        min_binding_size: wgpu::BufferSize::new(PARTICLE_BYTES),
                    },
                    count: None,
                },
            ],
        });
        let objects_layout =
            device.create_bind_group_layout(&wgpu::BindGroupLayoutDescriptor {
                label: Some("render objects"),
                entries: &[wgpu::BindGroupLayoutEntry {
                    binding: 0,
                    visibility: wgpu::ShaderStages::VERTEX,
                    ty: wgpu::BindingType::Buffer {
                        ty: wgpu::BufferBindingType::Storage { read_only: true },
                        has_dynamic_offset: false,
                        min_binding_size: wgpu::BufferSize::new(
                            std::mem::size_of::<ObjectGpu>() as u64
                        ),
                    },
                    count: None,
                }],
            });
        let objects_buffer = device.create_buffer(&wgpu::BufferDescriptor {
            label: Some("render objects"),
            size: (options.max_objects * std::mem::size_of::<ObjectGpu>()) as u64,
            usage: wgpu::BufferUsages::STORAGE | wgpu::BufferUsages::COPY_DST,
            mapped_at_creation: false,
        });
        let objects_group = device.create_bind_group(&wgpu::BindGroupDescriptor {
            label: Some("render objects"),
            layout: &objects_layout,
            entries: &[wgpu::BindGroupEntry {
                binding: 0,
                resource: objects_buffer.as_entire_binding(),
            }],
        });

        let terrain_src = concat!(
            include_str!("../clipmap/common.wgsl"),
            include_str!("../clipmap/terrain.wgsl")
        );
        let particle_module = device.create_shader_module(wgpu::ShaderModuleDescriptor {
            label: Some("render particles.wgsl"),
            source: wgpu::ShaderSource::Wgsl(
                format!("{terrain_src}{}", include_str!("particles.wgsl")).into(),
            ),
        });
        let mesh_module = device.create_shader_module(wgpu::ShaderModuleDescriptor {
            label: Some("render mesh.wgsl"),
            source: wgpu::ShaderSource::Wgsl(
                format!("{terrain_src}{}", include_str!("mesh.wgsl")).into(),
            ),
        });
        let depth_state = wgpu::DepthStencilState {
            format: depth_format,
            depth_write_enabled: Some(true),
            depth_compare: Some(wgpu::CompareFunction::Greater),
            stencil: Default::default(),
            bias: Default::default(),
        };
        let particle_layout = device.create_pipeline_layout(&wgpu::PipelineLayoutDescriptor {
            label: Some("render particles"),
            bind_group_layouts: &[Some(layout0), Some(layout1), Some(&patch_layout)],
            immediate_size: 0,
        });
        let particle_pipeline = device.create_render_pipeline(&wgpu::RenderPipelineDescriptor {
            label: Some("render particles"),
            layout: Some(&particle_layout),
            vertex: wgpu::VertexState {
                module: &particle_module,
                entry_point: Some("vs_particle"),
                compilation_options: Default::default(),
                buffers: &[],
            },
            primitive: wgpu::PrimitiveState {
                topology: wgpu::PrimitiveTopology::TriangleList,
                cull_mode: None,
                ..Default::default()
            },
            depth_stencil: Some(depth_state.clone()),
            multisample: Default::default(),
            fragment: Some(wgpu::FragmentState {
                module: &particle_module,
                entry_point: Some("fs_particle"),
                compilation_options: Default::default(),
                targets: &[Some(wgpu::ColorTargetState {
                    format: color_format,
                    blend: Some(wgpu::BlendState::ALPHA_BLENDING),
                    write_mask: wgpu::ColorWrites::ALL,
                })],
            }),
            multiview_mask: None,
            cache: None,
        });
        let mesh_layout = device.create_pipeline_layout(&wgpu::PipelineLayoutDescriptor {
            label: Some("render meshes"),
            bind_group_layouts: &[Some(layout0), Some(layout1), Some(&objects_layout)],
            immediate_size: 0,
        });
        let mesh_pipeline = device.create_render_pipeline(&wgpu::RenderPipelineDescriptor {
            label: Some("render meshes"),
            layout: Some(&mesh_layout),
            vertex: wgpu::VertexState {
                module: &mesh_module,
                entry_point: Some("vs_mesh"),
                compilation_options: Default::default(),
                buffers: &[Some(wgpu::VertexBufferLayout {
                    array_stride: 12,
                    step_mode: wgpu::VertexStepMode::Vertex,
                    attributes: &wgpu::vertex_attr_array![0 => Float32x3],
                })],
            },
            primitive: wgpu::PrimitiveState {
                topology: wgpu::PrimitiveTopology::TriangleList,
                cull_mode: None,
                ..Default::default()
            },
            depth_stencil: Some(depth_state),
            multisample: Default::default(),
            fragment: Some(wgpu::FragmentState {
                module: &mesh_module,
                entry_point: Some("fs_mesh"),
                compilation_options: Default::default(),
                targets: &[Some(wgpu::ColorTargetState {
                    format: color_format,
                    blend: None,
                    write_mask: wgpu::ColorWrites::ALL,
                })],
            }),
            multiview_mask: None,
            cache: None,
        });
        if let Some(e) = pollster::block_on(scope.pop()) {
            return Err(GpuError::Wgpu(e.to_string()));
        }
        let mut renderer = Self {
            options: options.clone(),
            patch_layout,
            patch_uniforms,
            patch_stride,
            particle_pipeline,
            objects_buffer,
            objects_group,
            mesh_pipeline,
            slots: (0..options.max_patches)
                .map(|_| Slot {
                    key: None,
                    own: None,
                    bound: None,
                })
                .collect(),
            meshes: Vec::new(),
            patch_cmds: Vec::with_capacity(options.max_patches),
            object_cmds: Vec::with_capacity(options.max_objects),
            scratch_particles: Vec::new(),
            scratch_objects: Vec::with_capacity(options.max_objects),
            mask: Vec::with_capacity(MAX_MASK_RECTS),
            stats: FrameStats::default(),
        };
        if options.slot_capacity > 0 {
            for i in 0..renderer.slots.len() {
                renderer.ensure_capacity(ctx, i, options.slot_capacity);
            }
        }
        renderer.stats.gpu_bytes = renderer.gpu_bytes();
        ctx.check()?;
        Ok(renderer)
    }

    /// The options the renderer was made with (and the compositing in use).
    pub fn options(&self) -> &RendererOptions {
        &self.options
    }

    /// The compositing in use.
    pub fn compositing(&self) -> Compositing {
        self.options.compositing
    }

    /// Switches the compositing from the next [`SceneRenderer::prepare`] on.
    pub fn set_compositing(&mut self, compositing: Compositing) {
        self.options.compositing = compositing;
    }

    /// Uploads a mesh once, with its linear albedo `colour` (each channel 0..=1).
    pub fn add_mesh(
        &mut self,
        ctx: &GpuContext,
        mesh: &TriMesh,
        colour: [f32; 3],
    ) -> Result<MeshId, GpuError> {
        mesh.validate("render mesh")
            .map_err(|e| invalid("mesh", e, "not a mesh the renderer can upload"))?;
        if !colour.iter().all(|c| (0.0..=1.0).contains(c)) {
            return Err(invalid(
                "mesh colour",
                format!("{colour:?}"),
                "each channel must be between 0 and 1",
            ));
        }
        let vertices = ctx
            .device
            .create_buffer_init(&wgpu::util::BufferInitDescriptor {
                label: Some("render mesh vertices"),
                contents: bytemuck::cast_slice(&mesh.positions),
                usage: wgpu::BufferUsages::VERTEX,
            });
        let indices = ctx
            .device
            .create_buffer_init(&wgpu::util::BufferInitDescriptor {
                label: Some("render mesh indices"),
                contents: bytemuck::cast_slice(&mesh.triangles),
                usage: wgpu::BufferUsages::INDEX,
            });
        self.meshes.push(MeshGpu {
            vertices,
            indices,
            index_count: (mesh.triangles.len() * 3) as u32,
            colour,
        });
        self.stats.gpu_bytes = self.gpu_bytes();
        Ok(MeshId(self.meshes.len() - 1))
    }

    /// Meshes uploaded so far.
    pub fn mesh_count(&self) -> usize {
        self.meshes.len()
    }

    fn ensure_capacity(&mut self, ctx: &GpuContext, slot: usize, particles: usize) {
        let have = self.slots[slot].own.as_ref().map_or(0, |(_, c)| *c);
        if have >= particles.max(1) {
            return;
        }
        let capacity = particles.max(1).max(self.options.slot_capacity);
        let buffer = ctx.device.create_buffer(&wgpu::BufferDescriptor {
            label: Some("render patch particles"),
            size: capacity as u64 * PARTICLE_BYTES,
            usage: wgpu::BufferUsages::STORAGE | wgpu::BufferUsages::COPY_DST,
            mapped_at_creation: false,
        });
        self.slots[slot].own = Some((buffer, capacity));
        self.slots[slot].bound = None;
    }

    fn bind(&mut self, ctx: &GpuContext, slot: usize, buffer: &wgpu::Buffer) {
        if self.slots[slot]
            .bound
            .as_ref()
            .is_some_and(|(b, _)| b == buffer)
        {
            return;
        }
        let group = ctx.device.create_bind_group(&wgpu::BindGroupDescriptor {
            label: Some("render patch"),
            layout: &self.patch_layout,
            entries: &[
                wgpu::BindGroupEntry {
                    binding: 0,
                    resource: wgpu::BindingResource::Buffer(wgpu::BufferBinding {
                        buffer: &self.patch_uniforms,
                        offset: 0,
                        size: wgpu::BufferSize::new(std::mem::size_of::<PatchGpu>() as u64),
                    }),
                },
                wgpu::BindGroupEntry {
                    binding: 1,
                    resource: buffer.as_entire_binding(),
                },
            ],
        });
        self.slots[slot].bound = Some((buffer.clone(), group));
    }

    /// Sets up this frame: each patch's particles (uploaded into its slot, or bound in place),
    /// origin, scale and alpha; the objects' transforms; the terrain mask of `clipmap` (live
    /// patches under [`Compositing::Masked`], none under [`Compositing::Paper`]).
    ///
    /// Errors (nothing is drawn from a frame that fails): more patches than
    /// [`RendererOptions::max_patches`] or objects than [`RendererOptions::max_objects`], a
    /// repeated patch key, a non-finite or out-of-range field (named), body ids not one per
    /// position, an unknown mesh, a GPU source without `STORAGE` usage or smaller than
    /// `count` particles.
    pub fn prepare(
        &mut self,
        ctx: &GpuContext,
        clipmap: &ClipmapRenderer,
        patches: &[PatchDraw<'_>],
        objects: &[ObjectDraw],
    ) -> Result<FrameStats, GpuError> {
        self.patch_cmds.clear();
        self.object_cmds.clear();
        self.mask.clear();
        self.validate_frame(patches, objects)?;

        // Slots: keep those whose key is drawn again, free the rest, then assign new keys.
        for slot in &mut self.slots {
            if slot
                .key
                .is_some_and(|k| !patches.iter().any(|p| p.key == k))
            {
                slot.key = None;
            }
        }
        let mut upload = 0u64;
        let mut stats = FrameStats::default();
        for (i, p) in patches.iter().enumerate() {
            let slot = match self.slots.iter().position(|s| s.key == Some(p.key)) {
                Some(s) => s,
                None => {
                    // validate_frame checked there are enough slots.
                    let s = self
                        .slots
                        .iter()
                        .position(|s| s.key.is_none())
                        .ok_or_else(|| invalid("patches", patches.len(), "no free slot"))?;
                    self.slots[s].key = Some(p.key);
                    s
                }
            };
            let (count, body_mode) = match p.particles {
                ParticleSource::Cpu {
                    positions,
                    body_ids,
                } => {
                    if p.alpha > 0.0 && !positions.is_empty() {
                        self.ensure_capacity(ctx, slot, positions.len());
                        self.scratch_particles.clear();
                        if body_ids.is_empty() {
                            self.scratch_particles
                                .extend(positions.iter().map(|q| [q[0], q[1], q[2], 0.0]));
                        } else {
                            self.scratch_particles.extend(
                                positions
                                    .iter()
                                    .zip(body_ids)
                                    .map(|(q, &b)| [q[0], q[1], q[2], b as f32]),
                            );
                        }
                        let (buffer, _) = self.slots[slot]
                            .own
                            .as_ref()
                            .expect("ensure_capacity made the buffer");
                        let buffer = buffer.clone();
                        ctx.queue.write_buffer(
                            &buffer,
                            0,
                            bytemuck::cast_slice(&self.scratch_particles),
                        );
                        upload += self.scratch_particles.len() as u64 * PARTICLE_BYTES;
                        self.bind(ctx, slot, &buffer);
                    }
                    (
                        positions.len() as u32,
                        if body_ids.is_empty() { 1.0 } else { 0.0 },
                    )
                }
                ParticleSource::Gpu { buffer, count } => {
                    if p.alpha > 0.0 && count > 0 {
                        self.bind(ctx, slot, buffer);
                    }
                    (count, 0.0)
                }
            };
            let params = PatchGpu {
                origin_scale: [p.origin_m.x, p.origin_m.y, p.origin_m.z, p.particle_scale_m],
                params: [
                    p.alpha.min(1.0),
                    self.options.granule_variation,
                    body_mode,
                    0.0,
                ],
            };
            ctx.queue.write_buffer(
                &self.patch_uniforms,
                i as u64 * self.patch_stride,
                bytemuck::bytes_of(&params),
            );
            upload += std::mem::size_of::<PatchGpu>() as u64;
            if p.alpha > 0.0 && count > 0 {
                self.patch_cmds.push(PatchDrawCmd {
                    slot,
                    uniform: i,
                    count,
                });
                stats.patches_drawn += 1;
                stats.particles_drawn += u64::from(count);
            }
            if self.options.compositing == Compositing::Masked && p.alpha >= 1.0 {
                self.mask.push([
                    p.rect_min_m[0],
                    p.rect_min_m[1],
                    p.rect_max_m[0],
                    p.rect_max_m[1],
                ]);
            }
        }
        clipmap.set_mask_rects(ctx, &self.mask)?;
        upload += 16 + 16 * self.mask.len() as u64;
        stats.masked_rects = self.mask.len() as u32;

        self.scratch_objects.clear();
        for (k, o) in objects.iter().enumerate() {
            let mesh = &self.meshes[o.mesh.0];
            self.scratch_objects.push(ObjectGpu {
                model: o.transform.to_cols_array_2d(),
                colour: [mesh.colour[0], mesh.colour[1], mesh.colour[2], 1.0],
            });
            self.object_cmds.push(ObjectDrawCmd {
                mesh: o.mesh.0,
                instance: k as u32,
            });
        }
        if !self.scratch_objects.is_empty() {
            ctx.queue.write_buffer(
                &self.objects_buffer,
                0,
                bytemuck::cast_slice(&self.scratch_objects),
            );
            upload += (self.scratch_objects.len() * std::mem::size_of::<ObjectGpu>()) as u64;
        }
        stats.objects_drawn = objects.len() as u32;
        stats.upload_bytes = upload;
        stats.gpu_bytes = self.gpu_bytes();
        self.stats = stats;
        Ok(stats)
    }

    fn validate_frame(
        &self,
        patches: &[PatchDraw<'_>],
        objects: &[ObjectDraw],
    ) -> Result<(), GpuError> {
        if patches.len() > self.options.max_patches {
            return Err(invalid(
                "patches",
                patches.len(),
                "more patches than RendererOptions::max_patches",
            ));
        }
        if objects.len() > self.options.max_objects {
            return Err(invalid(
                "objects",
                objects.len(),
                "more objects than RendererOptions::max_objects",
            ));
        }
        for (i, p) in patches.iter().enumerate() {
            if patches[..i].iter().any(|q| q.key == p.key) {
                return Err(invalid(
                    "PatchDraw::key",
                    p.key,
                    "two patches of one frame share a key",
                ));
            }
            if !(p.particle_scale_m > 0.0 && p.particle_scale_m.is_finite()) {
                return Err(invalid(
                    "PatchDraw::particle_scale_m",
                    p.particle_scale_m,
                    "must be positive and finite",
                ));
            }
            if !(0.0..=1.0).contains(&p.alpha) {
                return Err(invalid(
                    "PatchDraw::alpha",
                    p.alpha,
                    "must be between 0 and 1",
                ));
            }
            if !p.origin_m.is_finite() {
                return Err(invalid("PatchDraw::origin_m", p.origin_m, "must be finite"));
            }
            let r = [p.rect_min_m, p.rect_max_m];
            if !r.iter().flatten().all(|v| v.is_finite())
                || p.rect_min_m[0] > p.rect_max_m[0]
                || p.rect_min_m[1] > p.rect_max_m[1]
            {
                return Err(invalid(
                    "PatchDraw::rect_min_m/rect_max_m",
                    format!("{r:?}"),
                    "must be finite with min <= max",
                ));
            }
            match p.particles {
                ParticleSource::Cpu {
                    positions,
                    body_ids,
                } => {
                    if !body_ids.is_empty() && body_ids.len() != positions.len() {
                        return Err(invalid(
                            "ParticleSource::Cpu::body_ids",
                            body_ids.len(),
                            "must be empty or one per position",
                        ));
                    }
                }
                ParticleSource::Gpu { buffer, count } => {
                    if !buffer.usage().contains(wgpu::BufferUsages::STORAGE) {
                        return Err(invalid(
                            "ParticleSource::Gpu::buffer",
                            format!("{:?}", buffer.usage()),
                            "needs STORAGE usage",
                        ));
                    }
                    if u64::from(count) * PARTICLE_BYTES > buffer.size() {
                        return Err(invalid(
                            "ParticleSource::Gpu::count",
                            count,
                            "more particles than the buffer holds (16 bytes each)",
                        ));
                    }
                }
            }
        }
        for o in objects {
            if o.mesh.0 >= self.meshes.len() {
                return Err(invalid("ObjectDraw::mesh", o.mesh.0, "no such mesh"));
            }
            if !o.transform.is_finite() {
                return Err(invalid(
                    "ObjectDraw::transform",
                    format!("{:?}", o.transform),
                    "must be finite",
                ));
            }
        }
        Ok(())
    }

    /// What the last [`SceneRenderer::prepare`] set up.
    pub fn stats(&self) -> FrameStats {
        self.stats
    }

    /// Bytes of GPU buffers this renderer holds.
    pub fn gpu_bytes(&self) -> u64 {
        let slots: u64 = self
            .slots
            .iter()
            .filter_map(|s| s.own.as_ref())
            .map(|(b, _)| b.size())
            .sum();
        let meshes: u64 = self
            .meshes
            .iter()
            .map(|m| m.vertices.size() + m.indices.size())
            .sum();
        slots + meshes + self.patch_uniforms.size() + self.objects_buffer.size()
    }

    fn draw_scene(&self, pass: &mut wgpu::RenderPass<'_>, clipmap: &ClipmapRenderer) {
        let (_, group0) = clipmap.group0();
        let (_, group1) = clipmap.group1();
        if !self.patch_cmds.is_empty() {
            pass.set_pipeline(&self.particle_pipeline);
            pass.set_bind_group(0, group0, &[]);
            pass.set_bind_group(1, group1, &[]);
            for cmd in &self.patch_cmds {
                let Some((_, group)) = &self.slots[cmd.slot].bound else {
                    continue;
                };
                let offset = (cmd.uniform as u64 * self.patch_stride) as u32;
                pass.set_bind_group(2, group, &[offset]);
                pass.draw(0..6, 0..cmd.count);
            }
        }
        if !self.object_cmds.is_empty() {
            pass.set_pipeline(&self.mesh_pipeline);
            pass.set_bind_group(0, group0, &[]);
            pass.set_bind_group(1, group1, &[]);
            pass.set_bind_group(2, &self.objects_group, &[]);
            for cmd in &self.object_cmds {
                let mesh = &self.meshes[cmd.mesh];
                pass.set_vertex_buffer(0, mesh.vertices.slice(..));
                pass.set_index_buffer(mesh.indices.slice(..), wgpu::IndexFormat::Uint32);
                pass.draw_indexed(0..mesh.index_count, 0, cmd.instance..cmd.instance + 1);
            }
        }
    }

    /// Records the frame's passes into `color` and `depth` (the clipmap's formats), after
    /// [`ClipmapRenderer::update`] and [`SceneRenderer::prepare`]:
    /// - [`Compositing::Paper`]: shadow, terrain (clearing), particles and objects (depth
    ///   cleared, colour kept), terrain again (depth-tested against them);
    /// - [`Compositing::Masked`]: shadow, terrain (clearing; cut away under live patches),
    ///   particles and objects (depth-tested against the terrain).
    pub fn render(
        &self,
        encoder: &mut wgpu::CommandEncoder,
        clipmap: &ClipmapRenderer,
        color: &wgpu::TextureView,
        depth: &wgpu::TextureView,
    ) {
        clipmap.render_shadow(encoder);
        clipmap.render_terrain(encoder, color, depth, true);
        let paper = self.options.compositing == Compositing::Paper;
        {
            let mut pass = encoder.begin_render_pass(&wgpu::RenderPassDescriptor {
                label: Some("render particles and objects"),
                color_attachments: &[Some(wgpu::RenderPassColorAttachment {
                    view: color,
                    depth_slice: None,
                    resolve_target: None,
                    ops: wgpu::Operations {
                        load: wgpu::LoadOp::Load,
                        store: wgpu::StoreOp::Store,
                    },
                })],
                depth_stencil_attachment: Some(wgpu::RenderPassDepthStencilAttachment {
                    view: depth,
                    depth_ops: Some(wgpu::Operations {
                        load: if paper {
                            wgpu::LoadOp::Clear(0.0)
                        } else {
                            wgpu::LoadOp::Load
                        },
                        store: wgpu::StoreOp::Store,
                    }),
                    stencil_ops: None,
                }),
                ..Default::default()
            });
            self.draw_scene(&mut pass, clipmap);
        }
        if paper {
            clipmap.render_terrain(encoder, color, depth, false);
        }
    }
}

/// Reads a `Depth32Float` texture (with `COPY_SRC` usage) back: `width * height` depths, rows
/// from the top (image tests and depth probes).
pub fn read_depth(ctx: &GpuContext, texture: &wgpu::Texture) -> Result<Vec<f32>, GpuError> {
    if texture.format() != wgpu::TextureFormat::Depth32Float {
        return Err(invalid(
            "depth texture format",
            format!("{:?}", texture.format()),
            "must be Depth32Float",
        ));
    }
    let bytes = crate::readback::read_texture_layer(ctx, texture, 0, 4)?;
    Ok(bytemuck::pod_collect_to_vec(&bytes))
}
