//! Particle and object rendering with the terrain (lavapipe in CI), at 160 x 120: impostors
//! write the analytic sphere depth; particles occlude and are occluded by terrain in both
//! compositings; the masked compositing shows particles and no terrain inside a live patch's
//! rectangle and terrain outside it, and masks nothing for a patch still fading in; alpha 0
//! draws nothing and alpha 1 hides what is behind; a GPU-resident source draws as its CPU
//! copy; an object mesh appears where its transform puts it; slot buffers are not reallocated
//! from frame to frame; bad input is refused with the field named; a patch at rest, level with
//! a flat terrain or converted from dunes and settled, is within 3 delta E of the terrain
//! across its edge.

use glam::{Mat4, Vec3, Vec4};
use granterra_core::convert::calibration::Calibration;
use granterra_core::convert::{PatchSpec, ToGranulesOptions, to_granules};
use granterra_core::granular::Material;
use granterra_core::heightfield::{GeneratorKind, GeneratorSpec, Heightfield, generate};
use granterra_core::mesh::cuboid;
use granterra_gpu::camera::Camera;
use granterra_gpu::clipmap::{ClipmapOptions, ClipmapRenderer};
use granterra_gpu::context::gpu_test_context;
use granterra_gpu::render::{
    Compositing, ObjectDraw, ParticleSource, PatchDraw, RendererOptions, SceneRenderer, read_depth,
};
use granterra_gpu::{GpuContext, GpuError, OffscreenTarget};
use wgpu::util::DeviceExt;

const W: u32 = 160;
const H: u32 = 120;

/// A flat terrain at height 0 (64 x 64 samples, 1 m), or with a ridge 6 m high across
/// x = 28..=34 when `ridge`.
fn terrain(ridge: bool) -> Heightfield {
    let mut data = vec![0.0f32; 64 * 64];
    if ridge {
        for z in 0..64 {
            for x in 28..=34 {
                data[z * 64 + x] = 6.0;
            }
        }
    }
    Heightfield::from_vec(64, 64, 1.0, data).unwrap()
}

struct Bed {
    ctx: GpuContext,
    hf: Heightfield,
    clipmap: ClipmapRenderer,
    scene: SceneRenderer,
    target: OffscreenTarget,
    depth: wgpu::Texture,
    depth_view: wgpu::TextureView,
}

struct Frame {
    rgba: image::RgbaImage,
    depth: Vec<f32>,
}

impl Frame {
    fn depth_at(&self, x: u32, y: u32) -> f32 {
        self.depth[(y * W + x) as usize]
    }
    fn linear_at(&self, x: u32, y: u32) -> [f32; 3] {
        let p = self.rgba.get_pixel(x, y).0;
        [0, 1, 2].map(|i| srgb_to_linear(p[i]))
    }
}

fn srgb_to_linear(v: u8) -> f32 {
    let c = f32::from(v) / 255.0;
    if c <= 0.04045 {
        c / 12.92
    } else {
        ((c + 0.055) / 1.055).powf(2.4)
    }
}

impl Bed {
    fn new(ctx: GpuContext, hf: Heightfield, compositing: Compositing, sky: [f32; 3]) -> Self {
        let options = ClipmapOptions {
            n: 31,
            sky_color: sky,
            // No fog: the alpha test compares granule colours under two sky colours.
            fog_density: 0.0,
            ..Default::default()
        };
        Self::with_options(ctx, hf, compositing, &options)
    }

    fn with_options(
        ctx: GpuContext,
        hf: Heightfield,
        compositing: Compositing,
        options: &ClipmapOptions,
    ) -> Self {
        let clipmap = ClipmapRenderer::new(&ctx, &hf, options).unwrap();
        let scene = SceneRenderer::new(
            &ctx,
            &clipmap,
            &RendererOptions {
                compositing,
                ..Default::default()
            },
        )
        .unwrap();
        let target = OffscreenTarget::new(&ctx, W, H).unwrap();
        let depth = ctx.device.create_texture(&wgpu::TextureDescriptor {
            label: Some("test depth"),
            size: wgpu::Extent3d {
                width: W,
                height: H,
                depth_or_array_layers: 1,
            },
            mip_level_count: 1,
            sample_count: 1,
            dimension: wgpu::TextureDimension::D2,
            format: wgpu::TextureFormat::Depth32Float,
            usage: wgpu::TextureUsages::RENDER_ATTACHMENT | wgpu::TextureUsages::COPY_SRC,
            view_formats: &[],
        });
        let depth_view = depth.create_view(&Default::default());
        Self {
            ctx,
            hf,
            clipmap,
            scene,
            target,
            depth,
            depth_view,
        }
    }

    fn frame(
        &mut self,
        camera: &Camera,
        patches: &[PatchDraw<'_>],
        objects: &[ObjectDraw],
    ) -> Frame {
        self.clipmap
            .update(&self.ctx, &mut self.hf, camera, self.target.aspect());
        self.scene
            .prepare(&self.ctx, &self.clipmap, patches, objects)
            .unwrap();
        let mut encoder = self.ctx.device.create_command_encoder(&Default::default());
        self.scene.render(
            &mut encoder,
            &self.clipmap,
            &self.target.color_view,
            &self.depth_view,
        );
        self.ctx.queue.submit([encoder.finish()]);
        let rgba = self.target.read_rgba(&self.ctx).unwrap();
        let depth = read_depth(&self.ctx, &self.depth).unwrap();
        self.ctx.check().unwrap();
        Frame { rgba, depth }
    }
}

fn view_proj(camera: &Camera) -> Mat4 {
    camera.view_proj(W as f32 / H as f32)
}

/// The ray through the centre of pixel (x, y): origin (the eye) and unit direction.
fn pixel_ray(camera: &Camera, x: u32, y: u32) -> (Vec3, Vec3) {
    let inv = view_proj(camera).inverse();
    let ndc_x = (x as f32 + 0.5) / W as f32 * 2.0 - 1.0;
    let ndc_y = 1.0 - (y as f32 + 0.5) / H as f32 * 2.0;
    let p = inv * Vec4::new(ndc_x, ndc_y, 1.0, 1.0);
    let p = p.truncate() / p.w;
    (camera.eye, (p - camera.eye).normalize())
}

/// Reverse-Z depth of a world point.
fn depth_of(camera: &Camera, p: Vec3) -> f32 {
    let c = view_proj(camera) * p.extend(1.0);
    c.z / c.w
}

/// World position of pixel (x, y) at reverse-Z depth `d`.
fn unproject(camera: &Camera, x: u32, y: u32, d: f32) -> Vec3 {
    let inv = view_proj(camera).inverse();
    let ndc_x = (x as f32 + 0.5) / W as f32 * 2.0 - 1.0;
    let ndc_y = 1.0 - (y as f32 + 0.5) / H as f32 * 2.0;
    let p = inv * Vec4::new(ndc_x, ndc_y, d, 1.0);
    p.truncate() / p.w
}

/// Pixel of a world point.
fn pixel_of(camera: &Camera, p: Vec3) -> (u32, u32) {
    let c = view_proj(camera) * p.extend(1.0);
    let ndc = c.truncate() / c.w;
    let x = ((ndc.x + 1.0) * 0.5 * W as f32).floor() as u32;
    let y = ((1.0 - ndc.y) * 0.5 * H as f32).floor() as u32;
    (x, y)
}

fn one_particle<'a>(
    key: u64,
    centre: Vec3,
    diameter: f32,
    alpha: f32,
    pos: &'a [[f32; 3]],
) -> PatchDraw<'a> {
    PatchDraw {
        key,
        origin_m: centre,
        particle_scale_m: diameter,
        alpha,
        rect_min_m: [centre.x - diameter, centre.z - diameter],
        rect_max_m: [centre.x + diameter, centre.z + diameter],
        particles: ParticleSource::Cpu {
            positions: pos,
            body_ids: &[],
        },
    }
}

const ORIGIN: [[f32; 3]; 1] = [[0.0, 0.0, 0.0]];

#[test]
fn impostor_depth_is_the_analytic_sphere_depth_at_the_centre_pixel() {
    let Some(ctx) =
        gpu_test_context("impostor_depth_is_the_analytic_sphere_depth_at_the_centre_pixel")
    else {
        return;
    };
    let mut bed = Bed::new(ctx, terrain(false), Compositing::Masked, [0.4, 0.6, 0.8]);
    let camera = Camera::look_at(Vec3::new(32.0, 2.0, 10.0), Vec3::new(32.0, 2.0, 20.0));
    let centre = Vec3::new(32.0, 2.0, 20.0);
    let r = 0.5;
    for (x, y) in [(W / 2, H / 2), (W / 2 + 3, H / 2 - 2)] {
        let f = bed.frame(
            &camera,
            &[one_particle(1, centre, 2.0 * r, 1.0, &ORIGIN)],
            &[],
        );
        let (o, d) = pixel_ray(&camera, x, y);
        let oc = o - centre;
        let b = oc.dot(d);
        let disc = b * b - (oc.length_squared() - r * r);
        assert!(
            disc > 0.0,
            "pixel ({x}, {y}) misses the sphere analytically"
        );
        let hit = o + d * (-b - disc.sqrt());
        let expected = depth_of(&camera, hit);
        let got = f.depth_at(x, y);
        let rel = ((got - expected) / expected).abs();
        assert!(
            rel < 1e-4,
            "pixel ({x}, {y}): depth {got} vs analytic {expected} (relative error {rel:e})"
        );
        // Not the depth of the flat quad through the centre (1 / 20 closer than it).
        let quad = depth_of(&camera, centre);
        assert!(
            got > quad * 1.03,
            "depth {got} is the quad's {quad}, not the sphere's"
        );
    }
}

#[test]
fn particles_occlude_and_are_occluded_by_terrain_in_both_modes() {
    let Some(ctx) = gpu_test_context("particles_occlude_and_are_occluded_by_terrain_in_both_modes")
    else {
        return;
    };
    // Looking along +x at a 6 m ridge over x = 28..34: one granule in front of it, one behind.
    let camera = Camera::look_at(Vec3::new(10.0, 3.0, 32.0), Vec3::new(40.0, 3.0, 32.0));
    let front = Vec3::new(20.0, 2.0, 32.0);
    let behind = Vec3::new(45.0, 1.0, 36.0);
    let mut bed = Bed::new(
        ctx.clone(),
        terrain(true),
        Compositing::Paper,
        [0.4, 0.6, 0.8],
    );
    let bare = bed.frame(&camera, &[], &[]);
    for mode in [Compositing::Paper, Compositing::Masked] {
        bed.scene.set_compositing(mode);
        let patches = [
            one_particle(1, front, 1.0, 1.0, &ORIGIN),
            one_particle(2, behind, 1.0, 1.0, &ORIGIN),
        ];
        let f = bed.frame(&camera, &patches, &[]);
        let (fx, fy) = pixel_of(&camera, front);
        let expected = depth_of(&camera, front - Vec3::X * 0.5);
        let got = f.depth_at(fx, fy);
        assert!(
            ((got - expected) / expected).abs() < 2e-3,
            "{mode:?}: the granule in front of the ridge has depth {got}, expected about {expected}"
        );
        assert!(
            got > bare.depth_at(fx, fy),
            "{mode:?}: the ridge is in front of the granule"
        );
        let (bx, by) = pixel_of(&camera, behind);
        assert_eq!(
            f.depth_at(bx, by),
            bare.depth_at(bx, by),
            "{mode:?}: the granule behind the ridge shows through it"
        );
        assert_eq!(
            f.rgba.get_pixel(bx, by),
            bare.rgba.get_pixel(bx, by),
            "{mode:?}: the granule behind the ridge changed the colour there"
        );
    }
}

/// A bed of two overlapping layers of granules (diameter 0.4 m, 0.24 m apart) covering
/// x, z in 28..36 with its top 0.1 m below the flat terrain's surface.
fn buried_bed() -> (Vec3, Vec<[f32; 3]>) {
    let origin = Vec3::new(28.0, -0.5, 28.0);
    let s = 0.4;
    let step = 0.6; // diameters
    let n = (8.0 / (s * step)) as usize + 1;
    let mut pos = Vec::new();
    for layer in 0..2 {
        let off = 0.5 * step * layer as f32;
        for i in 0..n {
            for j in 0..n {
                pos.push([
                    i as f32 * step + off,
                    layer as f32 * 0.5,
                    j as f32 * step + off,
                ]);
            }
        }
    }
    (origin, pos)
}

/// The patch of [`buried_bed`]'s particles (0.4 m) over the square 28.5-35.5 m, at `alpha`.
fn bed_patch<'a>(origin: Vec3, pos: &'a [[f32; 3]], alpha: f32) -> PatchDraw<'a> {
    PatchDraw {
        key: 7,
        origin_m: origin,
        particle_scale_m: 0.4,
        alpha,
        rect_min_m: [28.5, 28.5],
        rect_max_m: [35.5, 35.5],
        particles: ParticleSource::Cpu {
            positions: pos,
            body_ids: &[],
        },
    }
}

#[test]
fn masked_mode_shows_particles_and_no_terrain_inside_a_live_patch_and_terrain_outside() {
    let Some(ctx) = gpu_test_context(
        "masked_mode_shows_particles_and_no_terrain_inside_a_live_patch_and_terrain_outside",
    ) else {
        return;
    };
    let camera = Camera::look_at(Vec3::new(32.0, 9.0, 20.0), Vec3::new(32.0, 0.0, 32.0));
    let (origin, pos) = buried_bed();
    let patch = |alpha: f32| bed_patch(origin, &pos, alpha);
    let mut bed = Bed::new(ctx, terrain(false), Compositing::Masked, [0.4, 0.6, 0.8]);
    let bare = bed.frame(&camera, &[], &[]);
    let live = bed.frame(&camera, &[patch(1.0)], &[]);
    let fading = bed.frame(&camera, &[patch(0.5)], &[]);
    bed.scene.set_compositing(Compositing::Paper);
    let paper = bed.frame(&camera, &[patch(1.0)], &[]);
    let (mut inside, mut outside) = (0, 0);
    for y in 0..H {
        for x in 0..W {
            let d0 = bare.depth_at(x, y);
            if d0 <= 0.0 {
                continue; // sky
            }
            let p = unproject(&camera, x, y, d0);
            let inner = (29.0..35.0).contains(&p.x) && (29.0..35.0).contains(&p.z);
            let outer = !(28.0..36.0).contains(&p.x) || !(28.0..36.0).contains(&p.z);
            let d = live.depth_at(x, y);
            if inner {
                inside += 1;
                assert!(
                    d > 0.0 && d < d0,
                    "masked, live: pixel ({x}, {y}) over ({:.2}, {:.2}) has depth {d}: not a buried granule (terrain {d0})",
                    p.x,
                    p.z
                );
            } else if outer {
                outside += 1;
                assert_eq!(
                    d, d0,
                    "masked, live: terrain changed outside the patch at ({x}, {y})"
                );
                assert_eq!(live.rgba.get_pixel(x, y), bare.rgba.get_pixel(x, y));
            }
            // A patch still fading in is not masked: the buried granules stay hidden; the
            // paper's second terrain pass hides them too.
            assert_eq!(fading.depth_at(x, y), d0, "masked, fading: ({x}, {y})");
            assert_eq!(
                paper.depth_at(x, y),
                d0,
                "paper: buried granule shows at ({x}, {y})"
            );
            assert_eq!(paper.rgba.get_pixel(x, y), bare.rgba.get_pixel(x, y));
        }
    }
    assert!(
        inside > 1000 && outside > 1000,
        "{inside} pixels inside, {outside} outside"
    );
}

#[test]
fn alpha_zero_draws_nothing_and_alpha_one_hides_the_background() {
    let Some(ctx) = gpu_test_context("alpha_zero_draws_nothing_and_alpha_one_hides_the_background")
    else {
        return;
    };
    // A granule against the sky, under two sky colours.
    let camera = Camera::look_at(Vec3::new(32.0, 2.0, 10.0), Vec3::new(32.0, 6.0, 20.0));
    let centre = Vec3::new(32.0, 6.0, 20.0);
    let (px, py) = pixel_of(&camera, centre);
    let mut colours = Vec::new();
    for sky in [[0.9, 0.1, 0.1], [0.1, 0.2, 0.9]] {
        for mode in [Compositing::Paper, Compositing::Masked] {
            let mut bed = Bed::new(ctx.clone(), terrain(false), mode, sky);
            let bare = bed.frame(&camera, &[], &[]);
            let zero = bed.frame(&camera, &[one_particle(1, centre, 1.0, 0.0, &ORIGIN)], &[]);
            assert_eq!(zero.rgba, bare.rgba, "{mode:?}: alpha 0 changed the colour");
            assert_eq!(
                zero.depth, bare.depth,
                "{mode:?}: alpha 0 changed the depth"
            );
            let one = bed.frame(&camera, &[one_particle(1, centre, 1.0, 1.0, &ORIGIN)], &[]);
            let half = bed.frame(&camera, &[one_particle(1, centre, 1.0, 0.5, &ORIGIN)], &[]);
            let (p, h, s) = (
                one.linear_at(px, py),
                half.linear_at(px, py),
                bare.linear_at(px, py),
            );
            for c in 0..3 {
                let mid = 0.5 * (p[c] + s[c]);
                assert!(
                    (h[c] - mid).abs() < 0.02,
                    "{mode:?}: alpha 0.5 channel {c} is {} , not halfway between {} and {}",
                    h[c],
                    p[c],
                    s[c]
                );
            }
            colours.push(*one.rgba.get_pixel(px, py));
        }
    }
    assert_ne!(colours[0], image::Rgba([0, 0, 0, 0]));
    for c in &colours[1..] {
        assert_eq!(*c, colours[0], "alpha 1 lets the sky colour through");
    }
}

#[test]
fn gpu_resident_positions_draw_as_their_cpu_copy() {
    let Some(ctx) = gpu_test_context("gpu_resident_positions_draw_as_their_cpu_copy") else {
        return;
    };
    let camera = Camera::look_at(Vec3::new(32.0, 9.0, 20.0), Vec3::new(32.0, 0.0, 32.0));
    let origin = Vec3::new(30.0, 0.0, 30.0);
    let pos: Vec<[f32; 3]> = (0..40)
        .map(|i| {
            [
                (i % 8) as f32 * 1.3,
                (i / 8) as f32 * 0.9,
                (i % 5) as f32 * 1.7,
            ]
        })
        .collect();
    let ids: Vec<u32> = (0..40).map(|i| i / 4).collect();
    let packed: Vec<[f32; 4]> = pos
        .iter()
        .zip(&ids)
        .map(|(p, &b)| [p[0], p[1], p[2], b as f32])
        .collect();
    let buffer = ctx
        .device
        .create_buffer_init(&wgpu::util::BufferInitDescriptor {
            label: Some("test positions"),
            contents: bytemuck::cast_slice(&packed),
            usage: wgpu::BufferUsages::STORAGE,
        });
    let mut bed = Bed::new(ctx, terrain(false), Compositing::Masked, [0.4, 0.6, 0.8]);
    let patch = |particles| PatchDraw {
        key: 3,
        origin_m: origin,
        particle_scale_m: 0.8,
        alpha: 1.0,
        rect_min_m: [30.0, 30.0],
        rect_max_m: [40.0, 40.0],
        particles,
    };
    let cpu = bed.frame(
        &camera,
        &[patch(ParticleSource::Cpu {
            positions: &pos,
            body_ids: &ids,
        })],
        &[],
    );
    let gpu = bed.frame(
        &camera,
        &[patch(ParticleSource::Gpu {
            buffer: &buffer,
            count: 40,
        })],
        &[],
    );
    let bare = bed.frame(&camera, &[], &[]);
    assert_ne!(cpu.depth, bare.depth);
    assert_eq!(cpu.depth, gpu.depth);
    assert_eq!(cpu.rgba, gpu.rgba);
}

#[test]
fn object_mesh_appears_where_its_transform_puts_it() {
    let Some(ctx) = gpu_test_context("object_mesh_appears_where_its_transform_puts_it") else {
        return;
    };
    let camera = Camera::look_at(Vec3::new(32.0, 3.0, 10.0), Vec3::new(32.0, 3.0, 40.0));
    let mut bed = Bed::new(
        ctx.clone(),
        terrain(false),
        Compositing::Masked,
        [0.4, 0.6, 0.8],
    );
    let cube = bed
        .scene
        .add_mesh(&ctx, &cuboid([2.0, 2.0, 2.0]), [0.6, 0.1, 0.1])
        .unwrap();
    let bare = bed.frame(&camera, &[], &[]);
    for centre in [Vec3::new(32.0, 3.0, 25.0), Vec3::new(36.0, 2.0, 28.0)] {
        let transform = Mat4::from_translation(centre) * Mat4::from_rotation_y(0.0);
        let f = bed.frame(
            &camera,
            &[],
            &[ObjectDraw {
                mesh: cube,
                transform,
            }],
        );
        let front = centre - Vec3::Z;
        let (x, y) = pixel_of(&camera, front);
        // The face is a plane: the pixel's ray meets it at z = centre.z - 1.
        let (o, d) = pixel_ray(&camera, x, y);
        let hit = o + d * ((front.z - o.z) / d.z);
        let expected = depth_of(&camera, hit);
        let got = f.depth_at(x, y);
        assert!(
            ((got - expected) / expected).abs() < 1e-4,
            "cube at {centre}: depth {got} vs front face {expected}"
        );
        let p = f.rgba.get_pixel(x, y).0;
        assert!(
            p[0] > p[2],
            "cube at {centre}: pixel {p:?} is not its red albedo"
        );
        // Far from the cube the frame is the bare terrain.
        let (fx, fy) = if centre.x > 33.0 { (10, 60) } else { (150, 60) };
        assert_eq!(f.depth_at(fx, fy), bare.depth_at(fx, fy));
    }
}

#[test]
fn slot_buffers_are_made_once_and_reused() {
    let Some(ctx) = gpu_test_context("slot_buffers_are_made_once_and_reused") else {
        return;
    };
    let camera = Camera::look_at(Vec3::new(32.0, 9.0, 20.0), Vec3::new(32.0, 0.0, 32.0));
    let (origin, pos) = buried_bed();
    let mut bed = Bed::new(ctx, terrain(false), Compositing::Masked, [0.4, 0.6, 0.8]);
    let mut sizes = Vec::new();
    for frame in 0..12u64 {
        // Patches come and go (a new key every 4 frames), never more particles than the first.
        let key = frame / 4;
        let n = pos.len() - (frame as usize % 3) * 10;
        let patch = PatchDraw {
            key,
            origin_m: origin,
            particle_scale_m: 0.4,
            alpha: 1.0,
            rect_min_m: [28.0, 28.0],
            rect_max_m: [36.0, 36.0],
            particles: ParticleSource::Cpu {
                positions: &pos[..n],
                body_ids: &[],
            },
        };
        bed.clipmap
            .update(&bed.ctx, &mut bed.hf, &camera, 4.0 / 3.0);
        let stats = bed
            .scene
            .prepare(&bed.ctx, &bed.clipmap, &[patch], &[])
            .unwrap();
        assert_eq!(stats.particles_drawn, n as u64);
        assert_eq!(stats.masked_rects, 1);
        assert!(stats.upload_bytes >= n as u64 * 16);
        sizes.push(stats.gpu_bytes);
    }
    assert!(
        sizes.iter().all(|&s| s == sizes[0]),
        "GPU bytes changed: {sizes:?}"
    );
}

#[test]
fn bad_frames_are_refused_with_the_field_named() {
    let Some(ctx) = gpu_test_context("bad_frames_are_refused_with_the_field_named") else {
        return;
    };
    let hf = terrain(false);
    let clipmap = ClipmapRenderer::new(
        &ctx,
        &hf,
        &ClipmapOptions {
            n: 31,
            ..Default::default()
        },
    )
    .unwrap();
    let bad_options = RendererOptions {
        max_patches: 17,
        ..Default::default()
    };
    let e = SceneRenderer::new(&ctx, &clipmap, &bad_options).unwrap_err();
    assert!(
        e.to_string().contains("RendererOptions::max_patches"),
        "{e}"
    );
    let mut scene = SceneRenderer::new(&ctx, &clipmap, &RendererOptions::default()).unwrap();
    let field = |e: GpuError| match e {
        GpuError::InvalidOption { field, .. } => field,
        other => panic!("unexpected error {other}"),
    };
    let p = one_particle(1, Vec3::ZERO, 1.0, 1.0, &ORIGIN);
    let cases: Vec<(Vec<PatchDraw<'_>>, &str)> = vec![
        (vec![PatchDraw { alpha: 1.5, ..p }], "PatchDraw::alpha"),
        (
            vec![PatchDraw {
                particle_scale_m: 0.0,
                ..p
            }],
            "PatchDraw::particle_scale_m",
        ),
        (
            vec![PatchDraw {
                origin_m: Vec3::new(f32::NAN, 0.0, 0.0),
                ..p
            }],
            "PatchDraw::origin_m",
        ),
        (vec![p, p], "PatchDraw::key"),
        (
            vec![PatchDraw {
                particles: ParticleSource::Cpu {
                    positions: &ORIGIN,
                    body_ids: &[1, 2],
                },
                ..p
            }],
            "ParticleSource::Cpu::body_ids",
        ),
        (
            (0..17).map(|k| PatchDraw { key: k, ..p }).collect(),
            "patches",
        ),
    ];
    for (patches, want) in cases {
        let e = scene.prepare(&ctx, &clipmap, &patches, &[]).unwrap_err();
        assert_eq!(field(e), want);
    }
    let e = scene
        .prepare(
            &ctx,
            &clipmap,
            &[],
            &[ObjectDraw {
                mesh: granterra_gpu::render::MeshId(0),
                transform: Mat4::IDENTITY,
            }],
        )
        .unwrap_err();
    assert_eq!(field(e), "ObjectDraw::mesh");
    let e = clipmap.set_mask_rects(&ctx, &[[0.0; 4]; 17]).unwrap_err();
    assert!(e.to_string().contains("mask rects"), "{e}");
    let e = "sideways".parse::<Compositing>().unwrap_err();
    assert!(e.to_string().contains("compositing"), "{e}");
}

#[test]
fn a_gpu_dem_patch_draws_in_place_as_its_read_back() {
    use granterra_gpu::dem::bench::{bench_bed, lab_chunk};
    use granterra_gpu::dem::{DemBuffer, GpuDemSim};
    let Some(ctx) = gpu_test_context("a_gpu_dem_patch_draws_in_place_as_its_read_back") else {
        return;
    };
    let lab = bench_bed(200).unwrap();
    let mut sim = GpuDemSim::new(&ctx, lab.sim().config()).unwrap();
    sim.upload(&lab_chunk(&lab)).unwrap();
    sim.step_frame().unwrap();
    let raw: Vec<[f32; 4]> = sim.read_buffer(DemBuffer::Positions).unwrap();
    let positions: Vec<[f32; 3]> = raw.iter().map(|p| [p[0], p[1], p[2]]).collect();
    let body_ids: Vec<u32> = raw.iter().map(|p| p[3] as u32).collect();
    assert_eq!(positions.len(), sim.particles());
    let origin = Vec3::new(32.0, 1.0, 32.0);
    let camera = Camera::look_at(
        origin + Vec3::new(-1.0, 0.9, -1.0),
        origin + Vec3::splat(0.2),
    );
    let patch = |particles| PatchDraw {
        key: 9,
        origin_m: origin,
        particle_scale_m: 0.05,
        alpha: 1.0,
        rect_min_m: [32.0, 32.0],
        rect_max_m: [32.5, 32.5],
        particles,
    };
    let mut bed = Bed::new(ctx, terrain(false), Compositing::Masked, [0.4, 0.6, 0.8]);
    let cpu = bed.frame(
        &camera,
        &[patch(ParticleSource::Cpu {
            positions: &positions,
            body_ids: &body_ids,
        })],
        &[],
    );
    let gpu = bed.frame(
        &camera,
        &[patch(ParticleSource::Gpu {
            buffer: sim.positions_buffer(),
            count: sim.particles() as u32,
        })],
        &[],
    );
    let bare = bed.frame(&camera, &[], &[]);
    let covered = cpu
        .depth
        .iter()
        .zip(&bare.depth)
        .filter(|(a, b)| a > b)
        .count();
    assert!(covered > 1000, "the bed covers only {covered} pixels");
    assert_eq!(cpu.depth, gpu.depth);
    assert_eq!(cpu.rgba, gpu.rgba);
}

/// CIELAB (D65) of an sRGB pixel mean given in linear light.
fn lab_of_linear(rgb: [f32; 3]) -> [f32; 3] {
    let [r, g, b] = rgb;
    let x = 0.4124 * r + 0.3576 * g + 0.1805 * b;
    let y = 0.2126 * r + 0.7152 * g + 0.0722 * b;
    let z = 0.0193 * r + 0.1192 * g + 0.9505 * b;
    let f = |t: f32| {
        if t > 0.008_856 {
            t.cbrt()
        } else {
            7.787 * t + 16.0 / 116.0
        }
    };
    let (fx, fy, fz) = (f(x / 0.950_47), f(y), f(z / 1.088_83));
    [116.0 * fy - 16.0, 500.0 * (fx - fy), 200.0 * (fy - fz)]
}

/// What a live patch's frame measures at the edge of its square, as CIELAB delta E (CIE76).
struct Seam {
    /// The mean colour in a band 0.2-1 m inside the square against the mean 0.2-1 m outside.
    across: f32,
    /// By side (-x, +x, -z, +z, those with 20 pixels or more in the bands), the mean colour
    /// in the inner band against the bare terrain's there.
    sides: Vec<f32>,
}

/// [`Seam`] of `live` over the square `lo`-`hi` (world x, z). A pixel's place is where the
/// bare terrain's depth (`bare`) puts it; pixels without terrain are left out.
fn seam(camera: &Camera, bare: &Frame, live: &Frame, lo: [f32; 2], hi: [f32; 2]) -> Seam {
    let (cx, cz) = (0.5 * (lo[0] + hi[0]), 0.5 * (lo[1] + hi[1]));
    let (hx, hz) = (0.5 * (hi[0] - lo[0]), 0.5 * (hi[1] - lo[1]));
    // Sums of linear colour and pixel counts by side (-x, +x, -z, +z): the live frame inside
    // and outside, the bare one inside.
    let mut sums = [[[0.0f64; 4]; 3]; 4];
    for y in 0..H {
        for x in 0..W {
            let d0 = bare.depth_at(x, y);
            if d0 <= 0.0 {
                continue;
            }
            let p = unproject(camera, x, y, d0);
            // Distance outside the square (negative inside), by the larger of the two axes.
            let (dx, dz) = ((p.x - cx).abs() - hx, (p.z - cz).abs() - hz);
            let side = if dx >= dz {
                usize::from(p.x > cx)
            } else {
                2 + usize::from(p.z > cz)
            };
            let d = dx.max(dz);
            let mut add = |band: usize, c: [f32; 3]| {
                let s = &mut sums[side][band];
                for k in 0..3 {
                    s[k] += f64::from(c[k]);
                }
                s[3] += 1.0;
            };
            if (-1.0..-0.2).contains(&d) {
                add(0, live.linear_at(x, y));
                add(2, bare.linear_at(x, y));
            } else if (0.2..1.0).contains(&d) {
                add(1, live.linear_at(x, y));
            }
        }
    }
    let lab = |s: [f64; 4]| lab_of_linear([0, 1, 2].map(|k| (s[k] / s[3]) as f32));
    let delta = |a: [f64; 4], b: [f64; 4]| {
        let (a, b) = (lab(a), lab(b));
        ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2) + (a[2] - b[2]).powi(2)).sqrt()
    };
    let total = |band: usize| {
        let mut t = [0.0f64; 4];
        for side in &sums {
            for k in 0..4 {
                t[k] += side[band][k];
            }
        }
        t
    };
    let (inner, outer) = (total(0), total(1));
    assert!(
        inner[3] > 200.0 && outer[3] > 200.0,
        "{} pixels inside, {} outside",
        inner[3],
        outer[3]
    );
    let across = delta(inner, outer);
    let sides: Vec<f32> = sums
        .iter()
        .filter(|s| s[0][3] >= 20.0)
        .map(|s| delta(s[0], s[2]))
        .collect();
    println!(
        "inside Lab {:?}, outside Lab {:?}: delta E {across:.2}; granules against the bare \
         terrain by side {sides:.2?}",
        lab(inner),
        lab(outer)
    );
    Seam { across, sides }
}

/// The colour difference across a live patch's edge, in the simplest case: masked
/// compositing, a lattice bed level with a flat terrain, seen from 12 m. The mean colour of
/// the granules in a band 0.2-1 m inside the patch's square against the terrain's in a band
/// 0.2-1 m outside, as CIELAB delta E (CIE76), at most 3 (a patch at rest is hard to tell
/// from the terrain). A settled patch on dunes is measured below.
#[test]
fn a_flat_patch_at_rest_is_within_three_delta_e_of_the_terrain_across_its_edge() {
    let Some(ctx) = gpu_test_context("a_patch_at_rest_is_within_three_delta_e") else {
        return;
    };
    let camera = Camera::look_at(Vec3::new(32.0, 9.0, 20.0), Vec3::new(32.0, 0.0, 32.0));
    let (origin, pos) = buried_bed();
    let patch = bed_patch(origin, &pos, 1.0);
    let mut bed = Bed::new(ctx, terrain(false), Compositing::Masked, [0.4, 0.6, 0.8]);
    let bare = bed.frame(&camera, &[], &[]);
    let live = bed.frame(&camera, &[patch], &[]);
    let de = seam(&camera, &bare, &live, [28.5, 28.5], [35.5, 35.5]).across;
    assert!(de <= 3.0, "delta E {de:.2} across the patch's edge");
}

/// A dune field like the demo's (crest 2.5 m, 1 m cells), 64 m square.
fn dunes() -> Heightfield {
    generate(&GeneratorSpec {
        kind: GeneratorKind::Dunes,
        size: [64, 64],
        seed: 2014,
        amplitude_m: 2.5,
        wavelength_m: 30.0,
        direction_deg: 20.0,
        ..Default::default()
    })
    .unwrap()
}

/// The seam of a patch converted from dunes and settled by the CPU stepper until at rest
/// (and past the settling drag, as the manager shows it): 7 m at 0.4 m in a trough at the
/// foot of a slip face (7 degrees at the centre, the damp sand's edge across the square),
/// masked compositing, the default lighting with shadows, seen from 15 m. At most 3 delta E
/// both for the mean colour 0.2-1 m inside the square against 0.2-1 m outside, and for the
/// granules 0.2-1 m inside against the bare terrain there (mean over the sides: opposite
/// sides do not cancel, and the terrain's own change across the edge is left out).
#[test]
fn a_settled_patch_on_dunes_is_within_three_delta_e_of_the_terrain_across_its_edge() {
    let Some(ctx) = gpu_test_context("a_settled_patch_on_dunes_is_within_three_delta_e") else {
        return;
    };
    const C: [f32; 2] = [16.0, 24.0];
    let hf = dunes();
    let spec = PatchSpec {
        center_m: [C[0], C[1]],
        size_m: 7.0,
        particle_scale_m: 0.4,
        depth_m: 1.2,
    };
    let patch = to_granules(&hf, &spec, &ToGranulesOptions::default()).unwrap();
    let mut sim = patch.build_sim(Material::default()).unwrap();
    let drag_frames = Calibration::default().settling.active_frames();
    let mut frames = 0u32;
    loop {
        let st = sim.step_frame().unwrap();
        frames += 1;
        if st.at_rest && frames >= drag_frames {
            break;
        }
        assert!(
            frames < 1500,
            "the patch is not at rest after {frames} frames"
        );
    }
    let pos: Vec<[f32; 3]> = sim.state().particles.xyz().collect();
    let n = hf.normal_at(C[0], C[1]);
    println!(
        "{} particles at rest after {frames} frames; slope at the centre {:.1} degrees",
        pos.len(),
        n.y.acos().to_degrees()
    );
    let h = hf.sample_bilinear(C[0], C[1]);
    let camera = Camera::look_at(
        Vec3::new(C[0], h + 9.0, C[1] - 12.0),
        Vec3::new(C[0], h, C[1]),
    );
    let draw = PatchDraw {
        key: 7,
        origin_m: patch.frame.origin_m,
        particle_scale_m: patch.frame.scale_m,
        alpha: 1.0,
        rect_min_m: spec.min_m(),
        rect_max_m: spec.max_m(),
        particles: ParticleSource::Cpu {
            positions: &pos,
            body_ids: &[],
        },
    };
    let options = ClipmapOptions {
        n: 31,
        shadows: true,
        ..Default::default()
    };
    let mut bed = Bed::with_options(ctx, hf, Compositing::Masked, &options);
    let bare = bed.frame(&camera, &[], &[]);
    let live = bed.frame(&camera, &[draw], &[]);
    let s = seam(&camera, &bare, &live, spec.min_m(), spec.max_m());
    let terrain = seam(&camera, &bare, &bare, spec.min_m(), spec.max_m()).across;
    let by_side = s.sides.iter().sum::<f32>() / s.sides.len() as f32;
    println!(
        "delta E across the edge {:.2} (the bare terrain's own {terrain:.2}), granules against \
         the bare terrain {by_side:.2} (mean over sides)",
        s.across
    );
    if s.across > 3.0 || by_side > 3.0 {
        let png = std::env::temp_dir().join("granterra-seam-dunes-actual.png");
        live.rgba.save(&png).unwrap();
        panic!(
            "delta E {:.2} across the patch's edge, {by_side:.2} against the terrain (the \
             frame: {})",
            s.across,
            png.display()
        );
    }
}
