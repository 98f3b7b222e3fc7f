//! The GPU depth render of the granules -> heightfield conversion: particles drawn as sphere
//! impostor quads into a `Depth32Float` texture by a top-down orthographic camera, each
//! fragment writing the true depth of the sphere's surface (`frag_depth`), read back
//! asynchronously (`map_async`, polled without blocking).
//!
//! The CPU reference is [`granterra_core::convert::depth_render`]: same inputs (world positions,
//! radius, [`OrthoCamera`]), same output ([`DepthImage`], cleared to 1, rows along z), same
//! coverage rule (pixel centres within the radius). The result goes to
//! [`granterra_core::convert::splice_depth`].

use std::sync::mpsc;

use glam::Vec3;
use granterra_core::convert::{DepthImage, OrthoCamera};

use crate::{GpuContext, GpuError};

/// Uniform of the depth pass.
///
/// Keep in sync with `DepthParams` in depth_render.wgsl.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, bytemuck::Pod, bytemuck::Zeroable)]
pub struct DepthParams {
    /// Lower (x, z) of the image, metres.
    pub min_xz: [f32; 2],
    /// Upper (x, z) of the image, metres.
    pub max_xz: [f32; 2],
    /// Camera height, metres.
    pub y_camera: f32,
    /// Near plane distance below the camera, metres.
    pub near: f32,
    /// Far plane distance below the camera, metres.
    pub far: f32,
    /// Particle radius, metres.
    pub radius: f32,
}

/// The depth pass's pipeline (created once, reused for every conversion).
#[derive(Debug)]
pub struct GpuDepthRenderer {
    pipeline: wgpu::RenderPipeline,
    layout: wgpu::BindGroupLayout,
}

/// A render whose read-back is in flight; [`PendingDepth::try_take`] polls without blocking.
#[derive(Debug)]
pub struct PendingDepth {
    buffer: wgpu::Buffer,
    padded_row: u32,
    width: u32,
    height: u32,
    camera: OrthoCamera,
    rx: mpsc::Receiver<Result<(), wgpu::BufferAsyncError>>,
    index: wgpu::SubmissionIndex,
}

impl GpuDepthRenderer {
    /// Builds the pipeline.
    pub fn new(ctx: &GpuContext) -> Self {
        let device = &ctx.device;
        let module = device.create_shader_module(wgpu::include_wgsl!("depth_render.wgsl"));
        let layout = device.create_bind_group_layout(&wgpu::BindGroupLayoutDescriptor {
            label: Some("depth_render"),
            entries: &[
                wgpu::BindGroupLayoutEntry {
                    binding: 0,
                    visibility: wgpu::ShaderStages::VERTEX_FRAGMENT,
                    ty: wgpu::BindingType::Buffer {
                        ty: wgpu::BufferBindingType::Uniform,
                        has_dynamic_offset: false,
                        min_binding_size: None,
                    },
                    count: None,
                },
                wgpu::BindGroupLayoutEntry {
                    binding: 1,
                    visibility: wgpu::ShaderStages::VERTEX,
                    ty: wgpu::BindingType::Buffer {
                        ty: wgpu::BufferBindingType::Storage { read_only: true },
                        has_dynamic_offset: false,
                        min_binding_size: None,
                    },
                    count: None,
                },
            ],
        });
        let pl = device.create_pipeline_layout(&wgpu::PipelineLayoutDescriptor {
            label: Some("depth_render"),
            bind_group_layouts: &[Some(&layout)],
            immediate_size: 0,
        });
        let pipeline = device.create_render_pipeline(&wgpu::RenderPipelineDescriptor {
            label: Some("depth_render"),
            layout: Some(&pl),
            vertex: wgpu::VertexState {
                module: &module,
                entry_point: Some("vs_main"),
                compilation_options: Default::default(),
                buffers: &[],
            },
            primitive: wgpu::PrimitiveState::default(),
            depth_stencil: Some(wgpu::DepthStencilState {
                format: wgpu::TextureFormat::Depth32Float,
                depth_write_enabled: Some(true),
                depth_compare: Some(wgpu::CompareFunction::Less),
                stencil: Default::default(),
                bias: Default::default(),
            }),
            multisample: Default::default(),
            fragment: Some(wgpu::FragmentState {
                module: &module,
                entry_point: Some("fs_main"),
                compilation_options: Default::default(),
                targets: &[],
            }),
            multiview_mask: None,
            cache: None,
        });
        Self { pipeline, layout }
    }

    /// Draws the particles and starts the read-back; returns at once.
    pub fn render(
        &self,
        ctx: &GpuContext,
        positions: &[Vec3],
        radius_m: f32,
        camera: &OrthoCamera,
        width: u32,
        height: u32,
    ) -> Result<PendingDepth, GpuError> {
        let bad =
            |field: &'static str, value: String, reason: &'static str| GpuError::InvalidOption {
                field,
                value,
                reason,
            };
        camera
            .validate()
            .map_err(|e| bad("OrthoCamera", e.to_string(), "a valid camera box"))?;
        let max = ctx.device.limits().max_texture_dimension_2d;
        if width == 0 || height == 0 || width > max || height > max {
            return Err(GpuError::InvalidSize {
                width,
                height,
                reason: "outside 1 ..= the adapter's largest 2D texture",
            });
        }
        if !(radius_m.is_finite() && radius_m > 0.0) {
            return Err(bad("radius_m", radius_m.to_string(), "positive and finite"));
        }
        let device = &ctx.device;
        let params = DepthParams {
            min_xz: camera.min_xz,
            max_xz: camera.max_xz,
            y_camera: camera.y_camera,
            near: camera.near,
            far: camera.far,
            radius: radius_m,
        };
        let uniform = wgpu::util::DeviceExt::create_buffer_init(
            device,
            &wgpu::util::BufferInitDescriptor {
                label: Some("depth_render params"),
                contents: bytemuck::bytes_of(&params),
                usage: wgpu::BufferUsages::UNIFORM,
            },
        );
        let mut packed: Vec<[f32; 4]> = positions.iter().map(|p| [p.x, p.y, p.z, 0.0]).collect();
        if packed.is_empty() {
            packed.push([0.0; 4]); // a binding may not be empty; nothing is drawn
        }
        let particles = wgpu::util::DeviceExt::create_buffer_init(
            device,
            &wgpu::util::BufferInitDescriptor {
                label: Some("depth_render particles"),
                contents: bytemuck::cast_slice(&packed),
                usage: wgpu::BufferUsages::STORAGE,
            },
        );
        let bind = device.create_bind_group(&wgpu::BindGroupDescriptor {
            label: Some("depth_render"),
            layout: &self.layout,
            entries: &[
                wgpu::BindGroupEntry {
                    binding: 0,
                    resource: uniform.as_entire_binding(),
                },
                wgpu::BindGroupEntry {
                    binding: 1,
                    resource: particles.as_entire_binding(),
                },
            ],
        });
        let texture = device.create_texture(&wgpu::TextureDescriptor {
            label: Some("depth_render target"),
            size: wgpu::Extent3d {
                width,
                height,
                depth_or_array_layers: 1,
            },
            mip_level_count: 1,
            sample_count: 1,
            dimension: wgpu::TextureDimension::D2,
            format: wgpu::TextureFormat::Depth32Float,
            usage: wgpu::TextureUsages::RENDER_ATTACHMENT | wgpu::TextureUsages::COPY_SRC,
            view_formats: &[],
        });
        let view = texture.create_view(&Default::default());
        let mut encoder = device.create_command_encoder(&wgpu::CommandEncoderDescriptor {
            label: Some("depth_render"),
        });
        {
            let mut pass = encoder.begin_render_pass(&wgpu::RenderPassDescriptor {
                label: Some("depth_render"),
                color_attachments: &[],
                depth_stencil_attachment: Some(wgpu::RenderPassDepthStencilAttachment {
                    view: &view,
                    depth_ops: Some(wgpu::Operations {
                        load: wgpu::LoadOp::Clear(1.0),
                        store: wgpu::StoreOp::Store,
                    }),
                    stencil_ops: None,
                }),
                timestamp_writes: None,
                occlusion_query_set: None,
                multiview_mask: None,
            });
            if !positions.is_empty() {
                pass.set_pipeline(&self.pipeline);
                pass.set_bind_group(0, &bind, &[]);
                pass.draw(0..6, 0..positions.len() as u32);
            }
        }
        let row = width * 4;
        let padded_row =
            row.div_ceil(wgpu::COPY_BYTES_PER_ROW_ALIGNMENT) * wgpu::COPY_BYTES_PER_ROW_ALIGNMENT;
        let buffer = device.create_buffer(&wgpu::BufferDescriptor {
            label: Some("depth_render readback"),
            size: u64::from(padded_row) * u64::from(height),
            usage: wgpu::BufferUsages::COPY_DST | wgpu::BufferUsages::MAP_READ,
            mapped_at_creation: false,
        });
        encoder.copy_texture_to_buffer(
            wgpu::TexelCopyTextureInfo {
                texture: &texture,
                mip_level: 0,
                origin: wgpu::Origin3d::ZERO,
                aspect: wgpu::TextureAspect::DepthOnly,
            },
            wgpu::TexelCopyBufferInfo {
                buffer: &buffer,
                layout: wgpu::TexelCopyBufferLayout {
                    offset: 0,
                    bytes_per_row: Some(padded_row),
                    rows_per_image: Some(height),
                },
            },
            wgpu::Extent3d {
                width,
                height,
                depth_or_array_layers: 1,
            },
        );
        let index = ctx.queue.submit([encoder.finish()]);
        let (tx, rx) = mpsc::channel();
        buffer.map_async(wgpu::MapMode::Read, .., move |r| {
            let _ = tx.send(r);
        });
        Ok(PendingDepth {
            buffer,
            padded_row,
            width,
            height,
            camera: *camera,
            rx,
            index,
        })
    }
}

impl PendingDepth {
    /// Polls the device without blocking; the depth image once the read-back has landed.
    pub fn try_take(&self, ctx: &GpuContext) -> Result<Option<DepthImage>, GpuError> {
        ctx.device.poll(wgpu::PollType::Poll)?;
        ctx.check()?;
        match self.rx.try_recv() {
            Ok(r) => {
                r.map_err(|e| GpuError::Readback(e.to_string()))?;
                Ok(Some(self.unpack()?))
            }
            Err(mpsc::TryRecvError::Empty) => Ok(None),
            Err(e) => Err(GpuError::Readback(e.to_string())),
        }
    }

    /// Blocks until the read-back has landed (for tests and tools, not the frame loop).
    pub fn wait(self, ctx: &GpuContext) -> Result<DepthImage, GpuError> {
        ctx.device.poll(wgpu::PollType::Wait {
            submission_index: Some(self.index.clone()),
            timeout: None,
        })?;
        ctx.check()?;
        self.rx
            .recv()
            .map_err(|e| GpuError::Readback(e.to_string()))?
            .map_err(|e| GpuError::Readback(e.to_string()))?;
        self.unpack()
    }

    fn unpack(&self) -> Result<DepthImage, GpuError> {
        let mut depth = Vec::with_capacity(self.width as usize * self.height as usize);
        {
            let view = self
                .buffer
                .get_mapped_range(..)
                .map_err(|e| GpuError::Readback(e.to_string()))?;
            for y in 0..self.height as usize {
                let start = y * self.padded_row as usize;
                let row: &[f32] =
                    bytemuck::cast_slice(&view[start..start + self.width as usize * 4]);
                depth.extend_from_slice(row);
            }
        }
        self.buffer.unmap();
        Ok(DepthImage {
            width: self.width,
            height: self.height,
            camera: self.camera,
            depth,
        })
    }
}
