//! An offscreen colour + depth target for headless frames and image tests.

use crate::{GpuContext, GpuError, readback};

/// Largest accepted side of an offscreen target, pixels.
pub const MAX_TARGET_SIDE: u32 = 8192;

/// A colour texture (`Rgba8UnormSrgb`) and a depth texture (`Depth32Float`) of one size.
#[derive(Debug)]
pub struct OffscreenTarget {
    /// Width, pixels.
    pub width: u32,
    /// Height, pixels.
    pub height: u32,
    /// The colour texture (`RENDER_ATTACHMENT | COPY_SRC | TEXTURE_BINDING`).
    pub color: wgpu::Texture,
    /// A view of the colour texture.
    pub color_view: wgpu::TextureView,
    /// The depth texture.
    pub depth: wgpu::Texture,
    /// A view of the depth texture.
    pub depth_view: wgpu::TextureView,
}

impl OffscreenTarget {
    /// Colour format of the target.
    pub const COLOR_FORMAT: wgpu::TextureFormat = wgpu::TextureFormat::Rgba8UnormSrgb;
    /// Depth format of the target.
    pub const DEPTH_FORMAT: wgpu::TextureFormat = wgpu::TextureFormat::Depth32Float;

    /// A target of `width x height` pixels (each side in 1..=8192).
    pub fn new(ctx: &GpuContext, width: u32, height: u32) -> Result<Self, GpuError> {
        if width == 0 || height == 0 {
            return Err(GpuError::InvalidSize {
                width,
                height,
                reason: "a side is zero",
            });
        }
        let max = MAX_TARGET_SIDE.min(ctx.device.limits().max_texture_dimension_2d);
        if width > max || height > max {
            return Err(GpuError::InvalidSize {
                width,
                height,
                reason: "a side exceeds the largest texture the device supports",
            });
        }
        let size = wgpu::Extent3d {
            width,
            height,
            depth_or_array_layers: 1,
        };
        let color = ctx.device.create_texture(&wgpu::TextureDescriptor {
            label: Some("offscreen colour"),
            size,
            mip_level_count: 1,
            sample_count: 1,
            dimension: wgpu::TextureDimension::D2,
            format: Self::COLOR_FORMAT,
            usage: wgpu::TextureUsages::RENDER_ATTACHMENT
                | wgpu::TextureUsages::COPY_SRC
                | wgpu::TextureUsages::TEXTURE_BINDING,
            view_formats: &[],
        });
        let depth = ctx.device.create_texture(&wgpu::TextureDescriptor {
            label: Some("offscreen depth"),
            size,
            mip_level_count: 1,
            sample_count: 1,
            dimension: wgpu::TextureDimension::D2,
            format: Self::DEPTH_FORMAT,
            usage: wgpu::TextureUsages::RENDER_ATTACHMENT,
            view_formats: &[],
        });
        let color_view = color.create_view(&Default::default());
        let depth_view = depth.create_view(&Default::default());
        Ok(Self {
            width,
            height,
            color,
            color_view,
            depth,
            depth_view,
        })
    }

    /// Width / height.
    pub fn aspect(&self) -> f32 {
        self.width as f32 / self.height as f32
    }

    /// Bytes of GPU memory the two textures take.
    pub fn gpu_bytes(&self) -> u64 {
        self.width as u64 * self.height as u64 * 8
    }

    /// Waits for submitted work and reads the colour texture back (sRGB-encoded RGBA8).
    pub fn read_rgba(&self, ctx: &GpuContext) -> Result<image::RgbaImage, GpuError> {
        let bytes = readback::read_texture_layer(ctx, &self.color, 0, 4)?;
        image::RgbaImage::from_raw(self.width, self.height, bytes)
            .ok_or_else(|| GpuError::Readback("colour readback has the wrong length".into()))
    }
}
