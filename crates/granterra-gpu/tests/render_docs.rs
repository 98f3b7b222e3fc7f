//! Writes the compositing screenshots `docs/composite-paper.png` and
//! `docs/composite-masked.png`: a patch of the committed dune heightmap
//! (assets/terrain/dunes16.png) converted to granules (`granterra_core::convert::to_granules`),
//! settled for a while on the CPU stepper with the room of a barrel carved out of it, and the
//! barrel (assets/models/barrel.obj) lying in that dent; the same frame under both
//! compositings. Ignored by default; run with
//! `cargo test -p granterra-gpu --test render_docs -- --ignored --nocapture`.

use std::path::Path;

use glam::{Mat4, Quat, Vec3};
use granterra_core::convert::{PatchSpec, ToGranulesOptions, to_granules};
use granterra_core::granular::{GranularSim, Material};
use granterra_core::heightfield::io::{LoadOptions, load};
use granterra_core::mesh::TriMesh;
use granterra_gpu::OffscreenTarget;
use granterra_gpu::camera::Camera;
use granterra_gpu::clipmap::{ClipmapOptions, ClipmapRenderer};
use granterra_gpu::context::gpu_test_context;
use granterra_gpu::render::{
    Compositing, ObjectDraw, ParticleSource, PatchDraw, RendererOptions, SceneRenderer,
};

/// Frames (20 ms) the bed settles before the picture.
const SETTLE_FRAMES: usize = 25;

#[test]
#[ignore = "writes docs/composite-*.png; run on demand"]
fn write_compositing_screenshots() {
    let Some(ctx) = gpu_test_context("write_compositing_screenshots") else {
        return;
    };
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("../..");
    let mut hf = load(
        &root.join("assets/terrain/dunes16.png"),
        &LoadOptions {
            cell_size_m: 1.0,
            height_range_m: [0.0, 8.0],
            ..Default::default()
        },
    )
    .unwrap();
    let barrel = TriMesh::load(root.join("assets/models/barrel.obj")).unwrap();

    // A 4 m patch at 8 cm granules on a dune flank.
    let centre = [120.0f32, 136.0];
    let spec = PatchSpec {
        center_m: centre,
        size_m: 4.0,
        particle_scale_m: 0.08,
        depth_m: 0.4,
    };
    let patch = to_granules(&hf, &spec, &ToGranulesOptions::default()).unwrap();
    let frame = patch.frame;
    let s = frame.scale_m;

    // The barrel lies on its side along x, sunk a third of its 0.6 m bilge into the sand.
    let ground = hf.sample_bilinear(centre[0], centre[1]);
    let axis = Vec3::new(centre[0], ground + 0.1, centre[1]);
    let orientation = Quat::from_rotation_z(std::f32::consts::FRAC_PI_2);
    let transform = Mat4::from_rotation_translation(orientation, axis);
    // Keep the granules clear of the barrel's bounding cylinder (radius 0.3 m, length 0.9 m).
    let clear = |p: Vec3| {
        let d = p - axis;
        let radial = (d.y * d.y + d.z * d.z).sqrt();
        !(d.x.abs() < 0.45 + 0.5 * s && radial < 0.3 + 0.5 * s)
    };
    let mut sim = GranularSim::new(patch.sim_config(Material::default())).unwrap();
    let offsets = granterra_core::granular::state::granule_offsets();
    let mut kept = 0usize;
    for g in patch.records() {
        let q = Quat::from_array(g.orientation);
        let c = Vec3::from(g.position);
        if offsets.iter().all(|&o| clear(frame.to_world(c + q * o))) {
            sim.add_granule(c, q, Vec3::ZERO, g.frozen != 0).unwrap();
            kept += 1;
        }
    }
    for _ in 0..SETTLE_FRAMES {
        sim.step_frame().unwrap();
    }
    let positions: Vec<[f32; 3]> = sim.state().particles.xyz().collect();
    eprintln!(
        "patch: {kept} of {} granules kept around the barrel, {} particles, settled {SETTLE_FRAMES} frames",
        patch.granules(),
        positions.len()
    );

    let docs = root.join("docs");
    let target = OffscreenTarget::new(&ctx, 960, 540).unwrap();
    let camera = Camera {
        fov_y_deg: 50.0,
        near: 0.1,
        far: 5_000.0,
        ..Camera::look_at(
            axis + Vec3::new(-3.2, 2.2, -3.0),
            axis + Vec3::new(0.3, -0.5, 0.4),
        )
    };
    let clip_options = ClipmapOptions {
        shadows: true,
        ..Default::default()
    };
    let mut clipmap = ClipmapRenderer::new(&ctx, &hf, &clip_options).unwrap();
    let mut scene = SceneRenderer::new(&ctx, &clipmap, &RendererOptions::default()).unwrap();
    let barrel_id = scene.add_mesh(&ctx, &barrel, [0.30, 0.12, 0.05]).unwrap();
    let (lo, hi) = (spec.min_m(), spec.max_m());
    let draw = PatchDraw {
        key: 1,
        origin_m: frame.origin_m,
        particle_scale_m: s,
        alpha: 1.0,
        rect_min_m: lo,
        rect_max_m: hi,
        particles: ParticleSource::Cpu {
            positions: &positions,
            body_ids: &[],
        },
    };
    for (mode, name) in [
        (Compositing::Paper, "composite-paper.png"),
        (Compositing::Masked, "composite-masked.png"),
    ] {
        scene.set_compositing(mode);
        clipmap.update(&ctx, &mut hf, &camera, target.aspect());
        let stats = scene
            .prepare(
                &ctx,
                &clipmap,
                &[draw],
                &[ObjectDraw {
                    mesh: barrel_id,
                    transform,
                }],
            )
            .unwrap();
        let mut encoder = ctx.device.create_command_encoder(&Default::default());
        scene.render(
            &mut encoder,
            &clipmap,
            &target.color_view,
            &target.depth_view,
        );
        ctx.queue.submit([encoder.finish()]);
        let img = target.read_rgba(&ctx).unwrap();
        ctx.check().unwrap();
        img.save(docs.join(name)).unwrap();
        eprintln!("wrote docs/{name}: {stats:?}");
    }
}
