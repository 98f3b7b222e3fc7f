//! The GPU clipmap renderer: level textures, footprint buffers, the shadow and terrain passes.

use glam::{Mat4, Vec3};
use granterra_core::heightfield::{Heightfield, Rect};
use wgpu::util::DeviceExt;

use super::geometry::{FootprintKind, Footprints, LevelLayout};
use super::levels::{ClipmapLevelsCpu, TexelRegion};
use crate::camera::Camera;
use crate::{GpuContext, GpuError, readback};

/// Most levels a clipmap may have (the size of the per-level uniform array).
pub const MAX_LEVELS: u32 = 16;

/// Most rectangles [`ClipmapRenderer::set_mask_rects`] accepts per frame (the size of the
/// mask uniform array in terrain.wgsl).
pub const MAX_MASK_RECTS: usize = 16;

/// Keep in sync with `TerrainMask` in terrain.wgsl.
#[repr(C)]
#[derive(Debug, Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
struct MaskGpu {
    /// x: number of rectangles in use.
    count: [u32; 4],
    /// World (min x, min z, max x, max z) per rectangle.
    rects: [[f32; 4]; MAX_MASK_RECTS],
}

/// Options of a [`ClipmapRenderer`]. Every field has a documented default.
#[derive(Debug, Clone)]
pub struct ClipmapOptions {
    /// Vertices per level side, `2^k - 1` in 15..=1023 (default: 255).
    pub n: u32,
    /// Number of levels, 1..=16; `None` derives it from the terrain size: the fewest levels
    /// whose coarsest half-extent `(n - 1) / 2 * s_0 * 2^(L-1)` covers the whole terrain from any
    /// viewer on it (default: `None`).
    pub levels: Option<u32>,
    /// Render a directional-light shadow map and look it up with 3x3 PCF (default: false).
    pub shadows: bool,
    /// Side of the shadow map, texels, 16..=8192 (default: 2048).
    pub shadow_map_size: u32,
    /// Shadow depth bias in shadow-map texels (world size of one texel), grown on slopes
    /// facing away from the light (default: 1.5).
    pub shadow_bias_texels: f32,
    /// Format of the colour target the terrain pass renders into (default: `Rgba8UnormSrgb`).
    pub color_format: wgpu::TextureFormat,
    /// Format of the depth target (default: `Depth32Float`; reverse-Z, see [`crate::camera`]).
    pub depth_format: wgpu::TextureFormat,
    /// Direction towards the sun, normalised internally (default: `[0.55, 0.62, 0.35]`).
    pub sun_direction: [f32; 3],
    /// Ambient share of the lighting, 0..=1 (default: 0.3).
    pub ambient: f32,
    /// World size over which the detail pattern's texture coordinates repeat, metres (default: 8).
    pub texture_repeat_m: f32,
    /// Fog density per metre; 0 disables fog (default: 0.0002).
    pub fog_density: f32,
    /// Linear sky colour used to clear and for fog (default: `[0.42, 0.58, 0.80]`).
    pub sky_color: [f32; 3],
    /// Tint each level with its own colour (blended across transitions), for debugging
    /// (default: false).
    pub tint_levels: bool,
    /// A level is drawn only when its extent `(n - 1) * s_l` is at least this factor times the
    /// viewer's height above the terrain (GPU Gems 2 ch. 2: finer levels would be sub-pixel);
    /// the finest drawn level is filled completely. 0 draws every level (default: 2.5).
    pub active_height_factor: f32,
}

impl Default for ClipmapOptions {
    fn default() -> Self {
        Self {
            n: 255,
            levels: None,
            shadows: false,
            shadow_map_size: 2048,
            shadow_bias_texels: 1.5,
            color_format: wgpu::TextureFormat::Rgba8UnormSrgb,
            depth_format: wgpu::TextureFormat::Depth32Float,
            sun_direction: [0.55, 0.62, 0.35],
            ambient: 0.3,
            texture_repeat_m: 8.0,
            fog_density: 0.0002,
            sky_color: [0.42, 0.58, 0.80],
            tint_levels: false,
            active_height_factor: 2.5,
        }
    }
}

impl ClipmapOptions {
    /// The level count [`ClipmapOptions::levels`] = `None` gives for a heightfield.
    pub fn derived_levels(n: u32, hf: &Heightfield) -> u32 {
        let half = ((n.max(3) - 1) / 2) as f64;
        let side = hf.width().max(hf.depth()) as f64 - 1.0;
        let mut levels = 1;
        while half * f64::from(1u32 << (levels - 1)) < side && levels < MAX_LEVELS {
            levels += 1;
        }
        levels
    }

    /// Checks every field, naming the first one out of range; returns the level layout.
    pub fn validate(&self) -> Result<LevelLayout, GpuError> {
        let layout = LevelLayout::new(self.n).ok_or_else(|| GpuError::InvalidOption {
            field: "ClipmapOptions::n",
            value: self.n.to_string(),
            reason: "must be 2^k - 1 between 15 and 1023",
        })?;
        if let Some(l) = self.levels
            && !(1..=MAX_LEVELS).contains(&l)
        {
            return Err(GpuError::InvalidOption {
                field: "ClipmapOptions::levels",
                value: l.to_string(),
                reason: "must be between 1 and 16",
            });
        }
        if self.shadows && !(16..=8192).contains(&self.shadow_map_size) {
            return Err(GpuError::InvalidOption {
                field: "ClipmapOptions::shadow_map_size",
                value: self.shadow_map_size.to_string(),
                reason: "must be between 16 and 8192",
            });
        }
        let finite = |v: f32| v.is_finite();
        if !self.sun_direction.iter().all(|v| finite(*v))
            || Vec3::from(self.sun_direction).length() < 1e-6
        {
            return Err(GpuError::InvalidOption {
                field: "ClipmapOptions::sun_direction",
                value: format!("{:?}", self.sun_direction),
                reason: "must be a finite non-zero vector",
            });
        }
        for (field, v, ok) in [
            (
                "ClipmapOptions::ambient",
                self.ambient,
                (0.0..=1.0).contains(&self.ambient),
            ),
            (
                "ClipmapOptions::texture_repeat_m",
                self.texture_repeat_m,
                self.texture_repeat_m > 0.0 && self.texture_repeat_m.is_finite(),
            ),
            (
                "ClipmapOptions::fog_density",
                self.fog_density,
                self.fog_density >= 0.0 && self.fog_density.is_finite(),
            ),
            (
                "ClipmapOptions::active_height_factor",
                self.active_height_factor,
                self.active_height_factor >= 0.0 && self.active_height_factor.is_finite(),
            ),
            (
                "ClipmapOptions::shadow_bias_texels",
                self.shadow_bias_texels,
                self.shadow_bias_texels >= 0.0 && self.shadow_bias_texels.is_finite(),
            ),
        ] {
            if !ok {
                return Err(GpuError::InvalidOption {
                    field,
                    value: v.to_string(),
                    reason: "out of range (see the field's documentation)",
                });
            }
        }
        Ok(layout)
    }
}

/// What one [`ClipmapRenderer::update`] did.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize)]
pub struct UpdateStats {
    /// Bytes written to the level textures.
    pub bytes_uploaded: u64,
    /// Texel regions written (one `write_texture` each).
    pub regions: u32,
    /// Levels whose origin moved.
    pub levels_moved: u32,
    /// Dirty heightfield rectangles consumed.
    pub dirty_rects: u32,
}

/// What the renderer draws and holds.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize)]
pub struct RenderStats {
    /// Triangles submitted per terrain pass (degenerate ones included; the shadow pass, when
    /// enabled, submits the same again).
    pub triangles_per_frame: u64,
    /// Indexed draw calls per terrain pass.
    pub draw_calls: u32,
    /// Footprint instances per terrain pass.
    pub instances: u32,
    /// Levels of the clipmap.
    pub levels: u32,
    /// Finest level drawn (levels below it are too fine for the viewer's height).
    pub finest_drawn_level: u32,
    /// Vertices per level side.
    pub n: u32,
    /// Bytes of GPU buffers and textures this renderer allocated.
    pub gpu_bytes: u64,
}

/// Keep in sync with `Globals` in common.wgsl.
#[repr(C)]
#[derive(Debug, Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
pub(crate) struct GlobalsGpu {
    view_proj: [[f32; 4]; 4],
    light_view_proj: [[f32; 4]; 4],
    camera_pos: [f32; 4],
    sun_dir: [f32; 4],
    terrain_rect: [f32; 4],
    grid: [f32; 4],
    shading: [f32; 4],
    params: [u32; 4],
    viewer: [f32; 4],
    sky: [f32; 4],
    levels: [[i32; 4]; MAX_LEVELS as usize],
}

/// Size of the `Globals` uniform, bytes (checked against the WGSL layout by a test).
pub const GLOBALS_SIZE: usize = std::mem::size_of::<GlobalsGpu>();

/// Per-instance vertex data: local offset of the footprint and its level.
#[repr(C)]
#[derive(Debug, Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
struct InstanceGpu {
    offset: [u32; 2],
    level: u32,
}

#[derive(Debug, Clone, Copy)]
struct Draw {
    kind: usize,
    first_instance: u32,
    instances: u32,
}

#[derive(Debug, Clone, Copy)]
struct TerrainInfo {
    origin: [f32; 2],
    cell: f32,
    width: usize,
    depth: usize,
    h_min: f32,
    h_max: f32,
}

/// The geometry clipmap terrain renderer (Asirvatham & Hoppe 2005).
///
/// Usage per frame: [`ClipmapRenderer::update`] (moves levels with the camera, uploads the
/// exposed texture strips and the heightfield's dirty rectangles, builds the draw list and the
/// frame's uniforms), then [`ClipmapRenderer::render`] (records the optional shadow pass and the
/// terrain pass into an encoder).
#[derive(Debug)]
pub struct ClipmapRenderer {
    options: ClipmapOptions,
    layout: LevelLayout,
    levels: u32,
    terrain: TerrainInfo,
    mirror: ClipmapLevelsCpu,
    footprints: Footprints,
    vertex_buffer: wgpu::Buffer,
    index_buffer: wgpu::Buffer,
    instance_buffer: wgpu::Buffer,
    globals_buffer: wgpu::Buffer,
    mask_buffer: wgpu::Buffer,
    height_texture: wgpu::Texture,
    shadow_view: wgpu::TextureView,
    layout0: wgpu::BindGroupLayout,
    layout1: wgpu::BindGroupLayout,
    group0: wgpu::BindGroup,
    group1: wgpu::BindGroup,
    terrain_pipeline: wgpu::RenderPipeline,
    shadow_pipeline: Option<wgpu::RenderPipeline>,
    draws: Vec<Draw>,
    stats: RenderStats,
}

fn height_range(hf: &Heightfield) -> (f32, f32) {
    let mut lo = f32::INFINITY;
    let mut hi = f32::NEG_INFINITY;
    for &h in hf.data() {
        lo = lo.min(h);
        hi = hi.max(h);
    }
    (lo, hi)
}

impl ClipmapRenderer {
    /// Creates the renderer for `hf`, uploading every level once (centred on the heightfield).
    pub fn new(
        ctx: &GpuContext,
        hf: &Heightfield,
        options: &ClipmapOptions,
    ) -> Result<Self, GpuError> {
        let layout = options.validate()?;
        let levels = options
            .levels
            .unwrap_or_else(|| ClipmapOptions::derived_levels(options.n, hf));
        let device = &ctx.device;
        let scope = device.push_error_scope(wgpu::ErrorFilter::Validation);

        let (h_min, h_max) = height_range(hf);
        let terrain = TerrainInfo {
            origin: hf.origin(),
            cell: hf.cell_size(),
            width: hf.width(),
            depth: hf.depth(),
            h_min,
            h_max,
        };
        let centre = [
            (hf.width() as f64 - 1.0) * 0.5,
            (hf.depth() as f64 - 1.0) * 0.5,
        ];
        let origins = layout.level_origins(centre, levels);
        let tex_size = layout.texture_size();
        let mirror = ClipmapLevelsCpu::new(hf, tex_size, &origins);
        let footprints = Footprints::new(&layout);

        let vertex_buffer = device.create_buffer_init(&wgpu::util::BufferInitDescriptor {
            label: Some("clipmap footprint vertices"),
            contents: bytemuck::cast_slice(&footprints.vertices),
            usage: wgpu::BufferUsages::VERTEX,
        });
        let index_buffer = device.create_buffer_init(&wgpu::util::BufferInitDescriptor {
            label: Some("clipmap footprint indices"),
            contents: bytemuck::cast_slice(&footprints.indices),
            usage: wgpu::BufferUsages::INDEX,
        });
        let max_instances = levels as u64 * 24;
        let instance_buffer = device.create_buffer(&wgpu::BufferDescriptor {
            label: Some("clipmap instances"),
            size: max_instances * std::mem::size_of::<InstanceGpu>() as u64,
            usage: wgpu::BufferUsages::VERTEX | wgpu::BufferUsages::COPY_DST,
            mapped_at_creation: false,
        });
        let globals_buffer = device.create_buffer(&wgpu::BufferDescriptor {
            label: Some("clipmap globals"),
            size: GLOBALS_SIZE as u64,
            usage: wgpu::BufferUsages::UNIFORM | wgpu::BufferUsages::COPY_DST,
            mapped_at_creation: false,
        });
        let mask_buffer = device.create_buffer(&wgpu::BufferDescriptor {
            label: Some("clipmap terrain mask"),
            size: std::mem::size_of::<MaskGpu>() as u64,
            usage: wgpu::BufferUsages::UNIFORM | wgpu::BufferUsages::COPY_DST,
            mapped_at_creation: false,
        });
        let height_texture = device.create_texture(&wgpu::TextureDescriptor {
            label: Some("clipmap level heights"),
            size: wgpu::Extent3d {
                width: tex_size,
                height: tex_size,
                depth_or_array_layers: levels,
            },
            mip_level_count: 1,
            sample_count: 1,
            dimension: wgpu::TextureDimension::D2,
            format: wgpu::TextureFormat::R32Float,
            usage: wgpu::TextureUsages::TEXTURE_BINDING
                | wgpu::TextureUsages::COPY_DST
                | wgpu::TextureUsages::COPY_SRC,
            view_formats: &[],
        });
        let height_view = height_texture.create_view(&wgpu::TextureViewDescriptor {
            dimension: Some(wgpu::TextureViewDimension::D2Array),
            ..Default::default()
        });
        let shadow_side = if options.shadows {
            options.shadow_map_size
        } else {
            1
        };
        let shadow_texture = device.create_texture(&wgpu::TextureDescriptor {
            label: Some("clipmap shadow map"),
            size: wgpu::Extent3d {
                width: shadow_side,
                height: shadow_side,
                depth_or_array_layers: 1,
            },
            mip_level_count: 1,
            sample_count: 1,
            dimension: wgpu::TextureDimension::D2,
            format: wgpu::TextureFormat::Depth32Float,
            usage: wgpu::TextureUsages::RENDER_ATTACHMENT | wgpu::TextureUsages::TEXTURE_BINDING,
            view_formats: &[],
        });
        let shadow_view = shadow_texture.create_view(&Default::default());
        let shadow_sampler = device.create_sampler(&wgpu::SamplerDescriptor {
            label: Some("clipmap shadow sampler"),
            address_mode_u: wgpu::AddressMode::ClampToEdge,
            address_mode_v: wgpu::AddressMode::ClampToEdge,
            mag_filter: wgpu::FilterMode::Linear,
            min_filter: wgpu::FilterMode::Linear,
            compare: Some(wgpu::CompareFunction::LessEqual),
            ..Default::default()
        });

        let layout0 = device.create_bind_group_layout(&wgpu::BindGroupLayoutDescriptor {
            label: Some("clipmap group 0"),
            entries: &[
                wgpu::BindGroupLayoutEntry {
                    binding: 0,
                    visibility: wgpu::ShaderStages::VERTEX_FRAGMENT,
                    ty: wgpu::BindingType::Buffer {
                        ty: wgpu::BufferBindingType::Uniform,
                        has_dynamic_offset: false,
                        min_binding_size: wgpu::BufferSize::new(GLOBALS_SIZE as u64),
                    },
                    count: None,
                },
                wgpu::BindGroupLayoutEntry {
                    binding: 1,
                    visibility: wgpu::ShaderStages::VERTEX,
                    ty: wgpu::BindingType::Texture {
                        sample_type: wgpu::TextureSampleType::Float { filterable: false },
                        view_dimension: wgpu::TextureViewDimension::D2Array,
                        multisampled: false,
                    },
                    count: None,
                },
            ],
        });
        let layout1 = device.create_bind_group_layout(&wgpu::BindGroupLayoutDescriptor {
            label: Some("clipmap group 1"),
            entries: &[
                wgpu::BindGroupLayoutEntry {
                    binding: 0,
                    visibility: wgpu::ShaderStages::FRAGMENT,
                    ty: wgpu::BindingType::Texture {
                        sample_type: wgpu::TextureSampleType::Depth,
                        view_dimension: wgpu::TextureViewDimension::D2,
                        multisampled: false,
                    },
                    count: None,
                },
                wgpu::BindGroupLayoutEntry {
                    binding: 1,
                    visibility: wgpu::ShaderStages::FRAGMENT,
                    ty: wgpu::BindingType::Sampler(wgpu::SamplerBindingType::Comparison),
                    count: None,
                },
                wgpu::BindGroupLayoutEntry {
                    binding: 2,
                    visibility: wgpu::ShaderStages::FRAGMENT,
                    ty: wgpu::BindingType::Buffer {
                        ty: wgpu::BufferBindingType::Uniform,
                        has_dynamic_offset: false,
                        min_binding_size: wgpu::BufferSize::new(
                            std::mem::size_of::<MaskGpu>() as u64
                        ),
                    },
                    count: None,
                },
            ],
        });
        let group0 = device.create_bind_group(&wgpu::BindGroupDescriptor {
            label: Some("clipmap group 0"),
            layout: &layout0,
            entries: &[
                wgpu::BindGroupEntry {
                    binding: 0,
                    resource: globals_buffer.as_entire_binding(),
                },
                wgpu::BindGroupEntry {
                    binding: 1,
                    resource: wgpu::BindingResource::TextureView(&height_view),
                },
            ],
        });
        let group1 = device.create_bind_group(&wgpu::BindGroupDescriptor {
            label: Some("clipmap group 1"),
            layout: &layout1,
            entries: &[
                wgpu::BindGroupEntry {
                    binding: 0,
                    resource: wgpu::BindingResource::TextureView(&shadow_view),
                },
                wgpu::BindGroupEntry {
                    binding: 1,
                    resource: wgpu::BindingResource::Sampler(&shadow_sampler),
                },
                wgpu::BindGroupEntry {
                    binding: 2,
                    resource: mask_buffer.as_entire_binding(),
                },
            ],
        });

        let vertex_layouts = [
            Some(wgpu::VertexBufferLayout {
                array_stride: 4,
                step_mode: wgpu::VertexStepMode::Vertex,
                attributes: &wgpu::vertex_attr_array![0 => Uint16x2],
            }),
            Some(wgpu::VertexBufferLayout {
                array_stride: std::mem::size_of::<InstanceGpu>() as u64,
                step_mode: wgpu::VertexStepMode::Instance,
                attributes: &wgpu::vertex_attr_array![1 => Uint32x2, 2 => Uint32],
            }),
        ];
        let primitive = wgpu::PrimitiveState {
            topology: wgpu::PrimitiveTopology::TriangleList,
            cull_mode: None,
            ..Default::default()
        };

        let terrain_module = device.create_shader_module(wgpu::ShaderModuleDescriptor {
            label: Some("clipmap terrain.wgsl"),
            source: wgpu::ShaderSource::Wgsl(
                concat!(include_str!("common.wgsl"), include_str!("terrain.wgsl")).into(),
            ),
        });
        let terrain_layout = device.create_pipeline_layout(&wgpu::PipelineLayoutDescriptor {
            label: Some("clipmap terrain"),
            bind_group_layouts: &[Some(&layout0), Some(&layout1)],
            immediate_size: 0,
        });
        let terrain_pipeline = device.create_render_pipeline(&wgpu::RenderPipelineDescriptor {
            label: Some("clipmap terrain"),
            layout: Some(&terrain_layout),
            vertex: wgpu::VertexState {
                module: &terrain_module,
                entry_point: Some("vs_main"),
                compilation_options: Default::default(),
                buffers: &vertex_layouts,
            },
            primitive,
            depth_stencil: Some(wgpu::DepthStencilState {
                format: options.depth_format,
                depth_write_enabled: Some(true),
                depth_compare: Some(wgpu::CompareFunction::Greater),
                stencil: Default::default(),
                bias: Default::default(),
            }),
            multisample: Default::default(),
            fragment: Some(wgpu::FragmentState {
                module: &terrain_module,
                entry_point: Some("fs_main"),
                compilation_options: Default::default(),
                targets: &[Some(wgpu::ColorTargetState {
                    format: options.color_format,
                    blend: None,
                    write_mask: wgpu::ColorWrites::ALL,
                })],
            }),
            multiview_mask: None,
            cache: None,
        });
        let shadow_pipeline = if options.shadows {
            let module = device.create_shader_module(wgpu::ShaderModuleDescriptor {
                label: Some("clipmap shadow.wgsl"),
                source: wgpu::ShaderSource::Wgsl(
                    concat!(include_str!("common.wgsl"), include_str!("shadow.wgsl")).into(),
                ),
            });
            let layout = device.create_pipeline_layout(&wgpu::PipelineLayoutDescriptor {
                label: Some("clipmap shadow"),
                bind_group_layouts: &[Some(&layout0)],
                immediate_size: 0,
            });
            Some(
                device.create_render_pipeline(&wgpu::RenderPipelineDescriptor {
                    label: Some("clipmap shadow"),
                    layout: Some(&layout),
                    vertex: wgpu::VertexState {
                        module: &module,
                        entry_point: Some("vs_shadow"),
                        compilation_options: Default::default(),
                        buffers: &vertex_layouts,
                    },
                    primitive,
                    depth_stencil: Some(wgpu::DepthStencilState {
                        format: wgpu::TextureFormat::Depth32Float,
                        depth_write_enabled: Some(true),
                        depth_compare: Some(wgpu::CompareFunction::Less),
                        stencil: Default::default(),
                        bias: Default::default(),
                    }),
                    multisample: Default::default(),
                    fragment: None,
                    multiview_mask: None,
                    cache: None,
                }),
            )
        } else {
            None
        };
        if let Some(e) = pollster::block_on(scope.pop()) {
            return Err(GpuError::Wgpu(e.to_string()));
        }

        let gpu_bytes = vertex_buffer.size()
            + index_buffer.size()
            + instance_buffer.size()
            + globals_buffer.size()
            + mask_buffer.size()
            + (tex_size as u64 * tex_size as u64 * levels as u64 * 4)
            + (shadow_side as u64 * shadow_side as u64 * 4);
        let renderer = Self {
            options: options.clone(),
            layout,
            levels,
            terrain,
            mirror,
            footprints,
            vertex_buffer,
            index_buffer,
            instance_buffer,
            globals_buffer,
            mask_buffer,
            height_texture,
            shadow_view,
            layout0,
            layout1,
            group0,
            group1,
            terrain_pipeline,
            shadow_pipeline,
            draws: Vec::new(),
            stats: RenderStats {
                levels,
                n: options.n,
                gpu_bytes,
                ..Default::default()
            },
        };
        for l in 0..levels {
            renderer.upload(
                ctx,
                &TexelRegion {
                    level: l,
                    x0: 0,
                    z0: 0,
                    w: tex_size,
                    h: tex_size,
                },
            );
        }
        ctx.check()?;
        Ok(renderer)
    }

    fn upload(&self, ctx: &GpuContext, r: &TexelRegion) -> u64 {
        let data = self.mirror.region_data(r);
        ctx.queue.write_texture(
            wgpu::TexelCopyTextureInfo {
                texture: &self.height_texture,
                mip_level: 0,
                origin: wgpu::Origin3d {
                    x: r.x0,
                    y: r.z0,
                    z: r.level,
                },
                aspect: wgpu::TextureAspect::All,
            },
            bytemuck::cast_slice(&data),
            wgpu::TexelCopyBufferLayout {
                offset: 0,
                bytes_per_row: Some(r.w * 4),
                rows_per_image: Some(r.h),
            },
            wgpu::Extent3d {
                width: r.w,
                height: r.h,
                depth_or_array_layers: 1,
            },
        );
        data.len() as u64 * 4
    }

    /// Follows the camera and the heightfield: moves the levels under `camera.eye` (uploading
    /// only the rows and columns that came into view), takes the heightfield's dirty rectangles
    /// and uploads the touched texels of every level, then builds the draw list and writes the
    /// frame's uniforms for a viewport of `aspect` = width / height.
    pub fn update(
        &mut self,
        ctx: &GpuContext,
        hf: &mut Heightfield,
        camera: &Camera,
        aspect: f32,
    ) -> UpdateStats {
        let dirty = hf.take_dirty();
        self.note_edits(hf, &dirty);
        let t = &self.terrain;
        let viewer = [
            f64::from(camera.eye.x - t.origin[0]) / f64::from(t.cell),
            f64::from(camera.eye.z - t.origin[1]) / f64::from(t.cell),
        ];
        let origins = self.layout.level_origins(viewer, self.levels);
        let before = self.mirror.origins();
        let levels_moved = before.iter().zip(&origins).filter(|(a, b)| a != b).count() as u32;
        let regions = self.mirror.update(hf, &origins, &dirty);
        let mut bytes = 0;
        for r in &regions {
            bytes += self.upload(ctx, r);
        }
        self.build_draws(ctx, hf, camera);
        self.write_globals(ctx, camera, aspect);
        UpdateStats {
            bytes_uploaded: bytes,
            regions: regions.len() as u32,
            levels_moved,
            dirty_rects: dirty.len() as u32,
        }
    }

    fn note_edits(&mut self, hf: &Heightfield, dirty: &[Rect]) {
        for r in dirty {
            for z in r.z0..r.z1().min(hf.depth()) {
                for x in r.x0..r.x1().min(hf.width()) {
                    let h = hf.get(x, z);
                    self.terrain.h_min = self.terrain.h_min.min(h);
                    self.terrain.h_max = self.terrain.h_max.max(h);
                }
            }
        }
    }

    /// The finest level drawn for a viewer `height` metres above the terrain.
    pub fn finest_drawn_level(&self, height: f32) -> u32 {
        let factor = self.options.active_height_factor;
        let extent0 = (self.layout.n - 1) as f32 * self.terrain.cell;
        let mut l = 0;
        while l + 1 < self.levels && extent0 * ((1u64 << l) as f32) < factor * height.max(0.0) {
            l += 1;
        }
        l
    }

    fn build_draws(&mut self, ctx: &GpuContext, hf: &Heightfield, camera: &Camera) {
        let t = self.terrain;
        let gx = ((camera.eye.x - t.origin[0]) / t.cell).round() as i64;
        let gz = ((camera.eye.z - t.origin[1]) / t.cell).round() as i64;
        let ground = hf.get_clamped(gx, gz);
        let finest = self.finest_drawn_level(camera.eye.y - ground);
        let origins = self.mirror.origins();
        let mut per_kind: Vec<Vec<InstanceGpu>> = vec![Vec::new(); FootprintKind::ALL.len()];
        let w_max = (t.width - 1) as i64;
        let d_max = (t.depth - 1) as i64;
        for l in finest..self.levels {
            let trim = (l > finest).then(|| {
                self.layout
                    .trim_position(origins[l as usize - 1], origins[l as usize])
            });
            let degenerate = l + 1 < self.levels;
            let o = origins[l as usize];
            for (kind, off) in self.layout.level_instances(trim, degenerate) {
                let ext = self.layout.footprint_extent(kind);
                // Footprint extent in heightfield samples; draw it only over the terrain.
                let x0 = (o[0] + off[0] as i64) << l;
                let x1 = (o[0] + (off[0] + ext[0]) as i64 - 1) << l;
                let z0 = (o[1] + off[1] as i64) << l;
                let z1 = (o[1] + (off[1] + ext[1]) as i64 - 1) << l;
                if x1 <= 0 || z1 <= 0 || x0 >= w_max || z0 >= d_max {
                    continue;
                }
                per_kind[kind.index()].push(InstanceGpu {
                    offset: off,
                    level: l,
                });
            }
        }
        let mut all = Vec::new();
        self.draws.clear();
        let mut triangles = 0u64;
        for (kind, instances) in per_kind.iter().enumerate() {
            if instances.is_empty() {
                continue;
            }
            self.draws.push(Draw {
                kind,
                first_instance: all.len() as u32,
                instances: instances.len() as u32,
            });
            triangles += instances.len() as u64 * (self.footprints.ranges[kind].2 as u64 / 3);
            all.extend_from_slice(instances);
        }
        if !all.is_empty() {
            ctx.queue
                .write_buffer(&self.instance_buffer, 0, bytemuck::cast_slice(&all));
        }
        self.stats.triangles_per_frame = triangles;
        self.stats.draw_calls = self.draws.len() as u32;
        self.stats.instances = all.len() as u32;
        self.stats.finest_drawn_level = finest;
    }

    fn light_view_proj(&self) -> (Mat4, f32) {
        let t = &self.terrain;
        let ext = [(t.width - 1) as f32 * t.cell, (t.depth - 1) as f32 * t.cell];
        let lo = Vec3::new(t.origin[0], t.h_min, t.origin[1]);
        let hi = Vec3::new(t.origin[0] + ext[0], t.h_max, t.origin[1] + ext[1]);
        let centre = (lo + hi) * 0.5;
        let r = ((hi - lo).length() * 0.5).max(1.0);
        let sun = Vec3::from(self.options.sun_direction).normalize();
        let up = if sun.y.abs() > 0.99 { Vec3::Z } else { Vec3::Y };
        let view = Mat4::look_at_rh(centre + sun * (2.0 * r), centre, up);
        let proj = Mat4::orthographic_rh(-r, r, -r, r, 0.0, 4.0 * r);
        let side = self.options.shadow_map_size.max(1) as f32;
        let texel_m = 2.0 * r / side;
        let bias_depth = self.options.shadow_bias_texels * texel_m / (4.0 * r);
        (proj * view, bias_depth)
    }

    fn write_globals(&self, ctx: &GpuContext, camera: &Camera, aspect: f32) {
        let t = &self.terrain;
        let (light_vp, bias) = self.light_view_proj();
        let sun = Vec3::from(self.options.sun_direction).normalize();
        let mut levels = [[0i32; 4]; MAX_LEVELS as usize];
        for (l, o) in self.mirror.origins().iter().enumerate() {
            levels[l] = [o[0] as i32, o[1] as i32, 0, 0];
        }
        let mut flags = 0;
        if self.options.shadows {
            flags |= 1;
        }
        if self.options.tint_levels {
            flags |= 2;
        }
        let sky = self.options.sky_color;
        let g = GlobalsGpu {
            view_proj: camera.view_proj(aspect).to_cols_array_2d(),
            light_view_proj: light_vp.to_cols_array_2d(),
            camera_pos: [
                camera.eye.x,
                camera.eye.y,
                camera.eye.z,
                self.options.fog_density,
            ],
            sun_dir: [sun.x, sun.y, sun.z, self.options.ambient],
            terrain_rect: [
                t.origin[0],
                t.origin[1],
                t.origin[0] + (t.width - 1) as f32 * t.cell,
                t.origin[1] + (t.depth - 1) as f32 * t.cell,
            ],
            grid: [
                t.origin[0],
                t.origin[1],
                t.cell,
                self.layout.transition_width() as f32,
            ],
            shading: [t.h_min, t.h_max, self.options.texture_repeat_m, bias],
            params: [
                self.layout.n,
                self.layout.texture_size(),
                self.levels,
                flags,
            ],
            viewer: [camera.eye.x, camera.eye.z, 0.0, 0.0],
            sky: [sky[0], sky[1], sky[2], 1.0],
            levels,
        };
        ctx.queue
            .write_buffer(&self.globals_buffer, 0, bytemuck::bytes_of(&g));
    }

    fn draw_all(&self, pass: &mut wgpu::RenderPass<'_>) {
        pass.set_bind_group(0, &self.group0, &[]);
        pass.set_vertex_buffer(0, self.vertex_buffer.slice(..));
        pass.set_vertex_buffer(1, self.instance_buffer.slice(..));
        pass.set_index_buffer(self.index_buffer.slice(..), wgpu::IndexFormat::Uint32);
        for d in &self.draws {
            let (base_vertex, first_index, count) = self.footprints.ranges[d.kind];
            pass.draw_indexed(
                first_index..first_index + count,
                base_vertex as i32,
                d.first_instance..d.first_instance + d.instances,
            );
        }
    }

    /// Records the frame: the shadow pass (when enabled), then the terrain pass into `color`
    /// (cleared to the sky colour) and `depth` (cleared to 0.0, reverse-Z). Call
    /// [`ClipmapRenderer::update`] first; the targets must have the formats of the options.
    pub fn render(
        &self,
        encoder: &mut wgpu::CommandEncoder,
        color: &wgpu::TextureView,
        depth: &wgpu::TextureView,
    ) {
        self.render_shadow(encoder);
        self.render_terrain(encoder, color, depth, true);
    }

    /// Records the shadow pass (nothing when shadows are off).
    pub fn render_shadow(&self, encoder: &mut wgpu::CommandEncoder) {
        let Some(pipeline) = &self.shadow_pipeline else {
            return;
        };
        let mut pass = encoder.begin_render_pass(&wgpu::RenderPassDescriptor {
            label: Some("clipmap shadow"),
            color_attachments: &[],
            depth_stencil_attachment: Some(wgpu::RenderPassDepthStencilAttachment {
                view: &self.shadow_view,
                depth_ops: Some(wgpu::Operations {
                    load: wgpu::LoadOp::Clear(1.0),
                    store: wgpu::StoreOp::Store,
                }),
                stencil_ops: None,
            }),
            ..Default::default()
        });
        pass.set_pipeline(pipeline);
        self.draw_all(&mut pass);
    }

    /// Records the terrain pass alone (the shadow map as last rendered). With `clear` the
    /// targets are cleared first (colour to the sky, depth to 0.0); without, the terrain is
    /// drawn over what they hold, depth-tested against it (the second terrain pass of the
    /// paper's compositing, [`crate::render::Compositing::Paper`]). Fragments inside the
    /// rectangles of [`ClipmapRenderer::set_mask_rects`] are discarded.
    pub fn render_terrain(
        &self,
        encoder: &mut wgpu::CommandEncoder,
        color: &wgpu::TextureView,
        depth: &wgpu::TextureView,
        clear: bool,
    ) {
        let sky = self.options.sky_color;
        let (color_load, depth_load) = if clear {
            (
                wgpu::LoadOp::Clear(wgpu::Color {
                    r: f64::from(sky[0]),
                    g: f64::from(sky[1]),
                    b: f64::from(sky[2]),
                    a: 1.0,
                }),
                wgpu::LoadOp::Clear(0.0),
            )
        } else {
            (wgpu::LoadOp::Load, wgpu::LoadOp::Load)
        };
        let mut pass = encoder.begin_render_pass(&wgpu::RenderPassDescriptor {
            label: Some("clipmap terrain"),
            color_attachments: &[Some(wgpu::RenderPassColorAttachment {
                view: color,
                depth_slice: None,
                resolve_target: None,
                ops: wgpu::Operations {
                    load: color_load,
                    store: wgpu::StoreOp::Store,
                },
            })],
            depth_stencil_attachment: Some(wgpu::RenderPassDepthStencilAttachment {
                view: depth,
                depth_ops: Some(wgpu::Operations {
                    load: depth_load,
                    store: wgpu::StoreOp::Store,
                }),
                stencil_ops: None,
            }),
            ..Default::default()
        });
        pass.set_pipeline(&self.terrain_pipeline);
        pass.set_bind_group(1, &self.group1, &[]);
        self.draw_all(&mut pass);
    }

    /// Sets the world rectangles `(min x, min z, max x, max z)` inside which the terrain pass
    /// draws nothing (the masked compositing cuts the terrain away under live particle
    /// patches); an empty slice draws the whole terrain (the default). Takes effect for the
    /// passes recorded afterwards and submitted after this call. Errors: more than
    /// [`MAX_MASK_RECTS`] rectangles, a non-finite coordinate, or a min above its max.
    pub fn set_mask_rects(&self, ctx: &GpuContext, rects: &[[f32; 4]]) -> Result<(), GpuError> {
        if rects.len() > MAX_MASK_RECTS {
            return Err(GpuError::InvalidOption {
                field: "mask rects",
                value: rects.len().to_string(),
                reason: "at most MAX_MASK_RECTS (16) rectangles per frame",
            });
        }
        let mut mask = MaskGpu {
            count: [rects.len() as u32, 0, 0, 0],
            rects: [[0.0; 4]; MAX_MASK_RECTS],
        };
        for (i, r) in rects.iter().enumerate() {
            if !r.iter().all(|v| v.is_finite()) || r[0] > r[2] || r[1] > r[3] {
                return Err(GpuError::InvalidOption {
                    field: "mask rect",
                    value: format!("{r:?}"),
                    reason: "must be finite (min x, min z, max x, max z) with min <= max",
                });
            }
            mask.rects[i] = *r;
        }
        ctx.queue
            .write_buffer(&self.mask_buffer, 0, bytemuck::bytes_of(&mask));
        Ok(())
    }

    /// Bind group 0 of the terrain shaders (the `Globals` uniform and the level heights) and
    /// its layout, for passes that share the frame's camera, sun and fog (the particle and
    /// mesh passes of [`crate::render`]).
    pub(crate) fn group0(&self) -> (&wgpu::BindGroupLayout, &wgpu::BindGroup) {
        (&self.layout0, &self.group0)
    }

    /// Bind group 1 of the terrain shaders (the shadow map, its sampler and the mask).
    pub(crate) fn group1(&self) -> (&wgpu::BindGroupLayout, &wgpu::BindGroup) {
        (&self.layout1, &self.group1)
    }

    /// Drawing and memory statistics of the last [`ClipmapRenderer::update`].
    pub fn stats(&self) -> RenderStats {
        self.stats
    }

    /// The options the renderer was made with.
    pub fn options(&self) -> &ClipmapOptions {
        &self.options
    }

    /// The level layout (`n`, `m`, texture size).
    pub fn layout(&self) -> LevelLayout {
        self.layout
    }

    /// Number of levels.
    pub fn levels(&self) -> u32 {
        self.levels
    }

    /// The CPU mirror of the level textures (what the GPU textures hold).
    pub fn levels_cpu(&self) -> &ClipmapLevelsCpu {
        &self.mirror
    }

    /// Reads level `level`'s height texture back from the GPU (`T * T` heights, rows along z).
    pub fn read_level_texels(&self, ctx: &GpuContext, level: u32) -> Result<Vec<f32>, GpuError> {
        if level >= self.levels {
            return Err(GpuError::InvalidOption {
                field: "level",
                value: level.to_string(),
                reason: "no such clipmap level",
            });
        }
        let bytes = readback::read_texture_layer(ctx, &self.height_texture, level, 4)?;
        Ok(bytemuck::pod_collect_to_vec(&bytes))
    }
}
