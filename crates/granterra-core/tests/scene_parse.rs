//! Scene TOML: defaults, valid files, and one-line errors naming file and field for bad ones.

use std::path::{Path, PathBuf};

use glam::Vec3;
use granterra_core::scene::{CameraPose, Scene, SceneError};

/// A fresh folder under the system temp dir for one test.
fn temp_dir(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("granterra-scene-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

fn write_scene(dir: &Path, text: &str) -> PathBuf {
    let p = dir.join("scene.toml");
    std::fs::write(&p, text).unwrap();
    p
}

/// Loads `text` as a scene file and returns the error message, checking it is one line that
/// names the file.
fn load_err(name: &str, text: &str) -> String {
    let dir = temp_dir(name);
    let p = write_scene(&dir, text);
    let err = Scene::load(&p).expect_err("the scene should be refused");
    let msg = err.to_string();
    assert!(!msg.contains('\n'), "not one line: {msg:?}");
    assert!(
        msg.starts_with(&p.display().to_string()),
        "does not name the file first: {msg}"
    );
    msg
}

#[test]
fn empty_scene_fills_every_default() {
    let dir = temp_dir("empty");
    let s = Scene::load(&write_scene(&dir, "")).unwrap();
    assert_eq!(s.name(), "scene");
    assert!(s.terrain.heightmap.is_none());
    assert_eq!(s.terrain.cell_size_m, 1.0);
    assert_eq!(s.terrain.height_range_m, [0.0, 60.0]);
    assert_eq!(s.terrain.origin_m, [0.0, 0.0]);
    assert_eq!(s.manager.settings.pool.size, 10);
    assert_eq!(s.manager.settings.pool.patch_size_m, 16.0);
    assert_eq!(s.manager.settings.pool.patch_depth_m, 2.0);
    assert_eq!(s.manager.settings.revert.after_s, 120.0);
    assert_eq!(s.manager.settings.conversion.fade_in_s, 1.0);
    assert_eq!(s.camera.fov_deg, 60.0);
    assert!(s.camera.position.is_none() && s.camera.path.is_empty());
    assert!(s.objects.is_empty() && s.patches.is_empty() && s.blocks.is_empty());
    assert_eq!(s.run.seconds, 10.0);
    assert_eq!(s.run.frames_every, 25);
    assert_eq!((s.run.width, s.run.height), (1280, 720));
}

#[test]
fn full_scene_parses_and_resolves_paths() {
    let dir = temp_dir("full");
    std::fs::create_dir_all(dir.join("maps")).unwrap();
    std::fs::write(dir.join("maps/h.png"), b"not read at load time").unwrap();
    std::fs::write(dir.join("barrel.obj"), b"v 0 0 0\n").unwrap();
    let p = write_scene(
        &dir,
        r#"
[terrain]
heightmap = "maps/h.png"
cell_size_m = 0.5
height_range_m = [-2.0, 30.0]
[manager]
pool_size = 4
patch_size_m = 8.0
[camera]
position = [0.0, 80.0, 0.0]
look_at = [256.0, 0.0, 256.0]
fov_deg = 45.0
[[object]]
mesh = "barrel.obj"
position = [10.0, 30.0, 12.0]
velocity = [0.0, -5.0, 0.0]
[[patch]]
center = [128.0, 128.0]
[[patch]]
center = [10.0, 20.0]
size_m = 4.0
[run]
seconds = 2.5
frames_every = 5
width = 64
height = 32
"#,
    );
    let s = Scene::load(&p).unwrap();
    assert_eq!(
        s.terrain.heightmap.as_deref(),
        Some(dir.join("maps/h.png").as_path())
    );
    assert_eq!(s.terrain.cell_size_m, 0.5);
    assert_eq!(s.terrain.height_range_m, [-2.0, 30.0]);
    assert_eq!(s.manager.settings.pool.size, 4);
    assert_eq!(s.manager.settings.pool.patch_size_m, 8.0);
    assert_eq!(
        s.manager.settings.pool.patch_depth_m, 2.0,
        "unset fields keep their defaults"
    );
    assert_eq!(s.objects.len(), 1);
    assert_eq!(s.objects[0].mesh, dir.join("barrel.obj"));
    assert_eq!(s.objects[0].density_kg_m3, 700.0);
    assert_eq!(s.patches.len(), 2);
    assert_eq!(s.patches[1].size_m, 4.0);
    assert_eq!(s.patches[0].particle_scale_m, None);
    assert_eq!(s.run.seconds, 2.5);
    assert_eq!((s.run.width, s.run.height, s.run.frames_every), (64, 32, 5));
    let pose = s.camera.pose_at(
        3.0,
        CameraPose {
            eye: Vec3::ZERO,
            target: Vec3::ONE,
        },
    );
    assert_eq!(pose.eye, Vec3::new(0.0, 80.0, 0.0));
    assert_eq!(pose.target, Vec3::new(256.0, 0.0, 256.0));
}

#[test]
fn camera_path_is_interpolated_linearly_and_held_at_the_ends() {
    let dir = temp_dir("path");
    let p = write_scene(
        &dir,
        "[camera]\npath = [\n  [1.0, 0.0, 10.0, 0.0, 5.0, 0.0, 5.0],\n  [3.0, 20.0, 30.0, 0.0, 5.0, 0.0, 25.0],\n]\n",
    );
    let s = Scene::load(&p).unwrap();
    let any = CameraPose {
        eye: Vec3::splat(99.0),
        target: Vec3::ZERO,
    };
    assert_eq!(s.camera.pose_at(0.0, any).eye, Vec3::new(0.0, 10.0, 0.0));
    let mid = s.camera.pose_at(2.5, any);
    assert!(
        (mid.eye - Vec3::new(15.0, 25.0, 0.0)).length() < 1e-5,
        "{mid:?}"
    );
    assert!(
        (mid.target - Vec3::new(5.0, 0.0, 20.0)).length() < 1e-5,
        "{mid:?}"
    );
    assert_eq!(s.camera.pose_at(10.0, any).eye, Vec3::new(20.0, 30.0, 0.0));
    assert_eq!(s.camera.path_duration(), 3.0);
}

#[test]
fn no_camera_uses_the_terrain_framing() {
    let s = Scene::parse("", Path::new("inline.toml"), Path::new(".")).unwrap();
    let frame = CameraPose {
        eye: Vec3::new(1.0, 2.0, 3.0),
        target: Vec3::new(4.0, 5.0, 6.0),
    };
    assert_eq!(s.camera.pose_at(0.0, frame), frame);
}

#[test]
fn unknown_field_names_table_key_and_line() {
    let msg = load_err("unknown", "[terrain]\ncell_size_m = 1.0\nhieght = 3\n");
    assert!(msg.contains("unknown field `hieght`"), "{msg}");
    assert!(msg.contains("in [terrain] (line 3)"), "{msg}");
    assert!(msg.contains("cell_size_m"), "lists the valid fields: {msg}");
}

#[test]
fn unknown_table_is_named_at_the_top_level() {
    let msg = load_err("unknown-table", "[terain]\ncell_size_m = 1.0\n");
    assert!(msg.contains("unknown field `terain`"), "{msg}");
    assert!(msg.contains("the top level (line 1)"), "{msg}");
}

#[test]
fn unknown_field_in_second_array_entry_names_the_index() {
    let msg = load_err(
        "unknown-patch",
        "[[patch]]\nsize_m = 4.0\n[[patch]]\nsize = 4.0\n",
    );
    assert!(msg.contains("unknown field `size`"), "{msg}");
    assert!(msg.contains("[patch[1]] (line 4)"), "{msg}");
}

#[test]
fn wrong_type_names_the_field() {
    let msg = load_err("wrong-type", "[terrain]\n\ncell_size_m = \"big\"\n");
    assert!(msg.contains("terrain.cell_size_m"), "{msg}");
    assert!(msg.contains("invalid type"), "{msg}");
    assert!(msg.contains("(line 3)"), "{msg}");
    let msg = load_err("wrong-type-int", "[run]\nwidth = -5\n");
    assert!(msg.contains("run.width"), "{msg}");
    let msg = load_err(
        "wrong-type-path",
        "[camera]\npath = [\n  [0.0, 1.0, 2.0, 3.0, 4.0, 5.0, 6.0],\n  [1.0, 1.0, 2.0],\n]\n",
    );
    assert!(msg.contains("camera.path"), "{msg}");
}

#[test]
fn malformed_toml_is_one_line() {
    let msg = load_err("syntax", "[terrain\ncell_size_m = 1.0\n");
    assert!(msg.contains("line 1"), "{msg}");
}

#[test]
fn nan_and_infinity_are_refused_by_name() {
    let msg = load_err("nan", "[terrain]\ncell_size_m = nan\n");
    assert!(msg.contains("terrain.cell_size_m: NaN"), "{msg}");
    let msg = load_err("inf", "[camera]\nposition = [0.0, inf, 0.0]\n");
    assert!(
        msg.contains("camera.position[1]: inf is not finite"),
        "{msg}"
    );
    let msg = load_err("nan-run", "[run]\nseconds = nan\n");
    assert!(msg.contains("run.seconds"), "{msg}");
}

#[test]
fn negative_and_zero_sizes_are_refused_by_name() {
    for (name, text, field) in [
        (
            "cell",
            "[terrain]\ncell_size_m = -1.0\n",
            "terrain.cell_size_m",
        ),
        (
            "cell0",
            "[terrain]\ncell_size_m = 0.0\n",
            "terrain.cell_size_m",
        ),
        (
            "range",
            "[terrain]\nheight_range_m = [10.0, 0.0]\n",
            "terrain.height_range_m",
        ),
        (
            "patch",
            "[manager]\npatch_size_m = -16.0\n",
            "manager.patch_size_m",
        ),
        ("pool", "[manager]\npool_size = 0\n", "manager.pool_size"),
        ("width", "[run]\nwidth = 0\n", "run.width"),
        ("height", "[run]\nheight = 100000\n", "run.height"),
        ("seconds", "[run]\nseconds = -1.0\n", "run.seconds"),
        ("fov", "[camera]\nfov_deg = 0.0\n", "camera.fov_deg"),
        (
            "hpatch",
            "[[patch]]\n[[patch]]\nsize_m = -2.0\n",
            "patch[1].size_m",
        ),
        (
            "scale",
            "[[patch]]\nparticle_scale_m = 0.0\n",
            "patch[0].particle_scale_m",
        ),
    ] {
        let msg = load_err(name, text);
        assert!(msg.contains(&format!(": {field}: ")), "{name}: {msg}");
    }
}

#[test]
fn camera_path_times_must_increase() {
    let msg = load_err(
        "path-order",
        "[camera]\npath = [[2.0, 0.0, 1.0, 0.0, 1.0, 0.0, 1.0], [1.0, 0.0, 1.0, 0.0, 1.0, 0.0, 2.0]]\n",
    );
    assert!(msg.contains("camera.path[1]"), "{msg}");
    let msg = load_err(
        "path-and-fixed",
        "[camera]\nposition = [0.0, 1.0, 0.0]\npath = [[0.0, 0.0, 1.0, 0.0, 1.0, 0.0, 1.0]]\n",
    );
    assert!(msg.contains("camera.path"), "{msg}");
}

#[test]
fn missing_heightmap_file_names_field_and_path() {
    let dir = temp_dir("missing");
    let p = write_scene(&dir, "[terrain]\nheightmap = \"nowhere/h.png\"\n");
    let err = Scene::load(&p).unwrap_err();
    assert!(matches!(err, SceneError::MissingFile { .. }), "{err:?}");
    let msg = err.to_string();
    assert!(msg.contains("terrain.heightmap: file not found"), "{msg}");
    assert!(
        msg.contains(&dir.join("nowhere/h.png").display().to_string()),
        "{msg}"
    );
}

#[test]
fn missing_object_mesh_is_refused() {
    let msg = load_err("mesh", "[[object]]\nmesh = \"none.obj\"\n");
    assert!(msg.contains("object[0].mesh: file not found"), "{msg}");
    let msg = load_err("mesh-empty", "[[object]]\nscale = 2.0\n");
    assert!(msg.contains("object[0].mesh: is required"), "{msg}");
}

#[test]
fn heightmap_and_generator_together_are_refused() {
    let dir = temp_dir("both");
    std::fs::write(dir.join("h.png"), b"x").unwrap();
    let p = write_scene(
        &dir,
        "[terrain]\nheightmap = \"h.png\"\n[terrain.generate]\n",
    );
    let msg = Scene::load(&p).unwrap_err().to_string();
    assert!(msg.contains(": terrain: give either"), "{msg}");
}

#[test]
fn missing_scene_file_is_a_read_error() {
    let err = Scene::load(Path::new("/nonexistent/granterra/scene.toml")).unwrap_err();
    assert!(matches!(err, SceneError::Read { .. }));
    assert!(
        err.to_string()
            .starts_with("/nonexistent/granterra/scene.toml: cannot read")
    );
}

#[test]
fn generator_table_is_checked_and_builds_the_terrain() {
    let msg = load_err("gen-kind", "[terrain.generate]\nkind = \"dnes\"\n");
    assert!(msg.contains("terrain.generate.kind"), "{msg}");
    assert!(msg.contains("unknown variant `dnes`"), "{msg}");
    let msg = load_err("gen-size", "[terrain.generate]\nsize = [0, 16]\n");
    assert!(msg.contains(": terrain.generate.size: "), "{msg}");
    let msg = load_err(
        "gen-unknown",
        "[terrain.generate]\nkind = \"dunes\"\nheight = 3.0\n",
    );
    assert!(
        msg.contains("unknown field `height` in [terrain.generate] (line 3)"),
        "{msg}"
    );

    let dir = temp_dir("gen-ok");
    let p = write_scene(
        &dir,
        "[terrain]\norigin_m = [100.0, -50.0]\n[terrain.generate]\nkind = \"dunes\"\nsize = [33, 17]\ncell_size_m = 2.0\nseed = 7\n",
    );
    let hf = Scene::load(&p).unwrap().build_heightfield().unwrap();
    assert_eq!((hf.width(), hf.depth()), (33, 17));
    assert_eq!(hf.cell_size(), 2.0);
    assert_eq!(hf.origin(), [100.0, -50.0]);
    let (lo, hi) = hf
        .data()
        .iter()
        .fold((f32::MAX, f32::MIN), |(a, b), &h| (a.min(h), b.max(h)));
    assert!(hi > lo, "dunes are not flat");
}

#[test]
fn corrupt_heightmap_is_a_terrain_error_naming_the_file() {
    let dir = temp_dir("corrupt");
    std::fs::write(dir.join("h.png"), b"\x89PNG\r\n\x1a\nthis is not a png").unwrap();
    let p = write_scene(&dir, "[terrain]\nheightmap = \"h.png\"\n");
    let scene = Scene::load(&p).unwrap();
    let err = scene.build_heightfield().unwrap_err();
    let msg = err.to_string();
    assert!(matches!(err, SceneError::Terrain { .. }), "{err:?}");
    assert!(!msg.contains('\n'), "{msg}");
    assert!(msg.contains("terrain.heightmap"), "{msg}");
    assert!(msg.contains("h.png"), "{msg}");
}

#[test]
fn blocks_and_material_parse_and_are_checked() {
    let dir = temp_dir("blocks");
    let p = write_scene(
        &dir,
        "[material]\npreset = \"gravel\"\nfriction = 0.7\n\
         [[block]]\nshape = \"cylinder\"\ncenter = [3.2, 3.2]\nradius_m = 0.6\nheight_m = 0.6\nparticle_scale_m = 0.05\n\
         [[block]]\nshape = \"box\"\nmin = [0.0, 0.0, 0.0]\nmax = [1.0, 0.5, 1.0]\nparticle_scale_m = 0.05\n",
    );
    let s = Scene::load(&p).unwrap();
    assert_eq!(s.blocks.len(), 2);
    assert_eq!(s.material.friction, Some(0.7));
    assert_eq!(s.blocks[0].particle_scale_m(), 0.05);

    let msg = load_err("material-nan", "[material]\nfriction = nan\n");
    assert!(msg.contains("material.friction"), "{msg}");
    let msg = load_err("material-unknown", "[material]\nfrcition = 0.5\n");
    assert!(
        msg.contains("unknown field `frcition` in [material] (line 2)"),
        "{msg}"
    );
    let msg = load_err("block-shape", "[[block]]\nshape = \"sphere\"\n");
    assert!(msg.contains("block[0]"), "{msg}");
    assert!(msg.contains("sphere"), "{msg}");
    let msg = load_err(
        "block-unknown",
        "[[block]]\nshape = \"cylinder\"\ncenter = [0.0, 0.0]\nradius_m = 1.0\nheight_m = 1.0\nparticle_scale_m = 0.1\nradius = 2.0\n",
    );
    assert!(msg.contains("radius"), "{msg}");
    assert!(msg.contains("[block[0]]"), "{msg}");
    let msg = load_err(
        "block-negative",
        "[[block]]\nshape = \"cylinder\"\ncenter = [0.0, 0.0]\nradius_m = -1.0\nheight_m = 1.0\nparticle_scale_m = 0.1\n",
    );
    assert!(msg.contains(": block[0].radius_m: "), "{msg}");
    let msg = load_err(
        "block-box",
        "[[block]]\nshape = \"box\"\nmin = [0.0, 0.0, 0.0]\nmax = [1.0, 0.0, 1.0]\nparticle_scale_m = 0.1\n",
    );
    assert!(msg.contains(": block[0].max[1]: "), "{msg}");
}

#[test]
fn the_world_fields_default_and_expand_into_spawns() {
    let dir = temp_dir("world-defaults");
    let s = Scene::load(&write_scene(&dir, "")).unwrap();
    assert_eq!(s.manager.trigger.lookahead_s, 0.5);
    assert_eq!(s.manager.settings.pool.min_depth_d, 3.0);
    assert_eq!(
        s.manager.trigger.scale_bands,
        vec![[0.0, 0.1], [60.0, 0.2], [150.0, 0.4]]
    );
    assert_eq!(s.manager.trigger.particle_scale_m, None);
    assert_eq!(s.manager.trigger.finest_scale(), 0.1);
    assert_eq!(s.manager.trigger.scale_for_distance(10.0), 0.1);
    assert_eq!(s.manager.trigger.scale_for_distance(60.0), 0.2);
    assert_eq!(s.manager.trigger.scale_for_distance(1000.0), 0.4);

    std::fs::write(dir.join("m.obj"), "v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n").unwrap();
    let p = write_scene(
        &dir,
        "[manager]\nparticle_scale_m = 0.3\nlookahead_s = 1.0\n\
         [[object]]\nmesh = \"m.obj\"\nspawn_at_s = 2.0\nposition = [1.0, 5.0, 1.0]\n\
         repeat_every_s = 10.0\nrepeat_count = 3\nrepeat_step_m = [4.0, 0.0, -1.0]\n\
         [[object]]\nmesh = \"m.obj\"\nspawn_at_s = 5.0\n\
         [[patch]]\nparticle_scale_m = 0.5\n",
    );
    let s = Scene::load(&p).unwrap();
    assert_eq!(
        s.manager.trigger.scale_for_distance(1000.0),
        0.3,
        "fixed scale"
    );
    assert_eq!(s.manager.trigger.finest_scale(), 0.3);
    assert_eq!(s.objects[1].repeat_count, 1);
    assert_eq!(s.objects[1].repeat_step_m, [0.0; 3]);
    assert_eq!(s.patches[0].particle_scale_m, Some(0.5));
    let spawns = s.object_spawns();
    let got: Vec<(usize, f32, [f32; 3])> = spawns
        .iter()
        .map(|sp| (sp.object, sp.time_s, sp.position))
        .collect();
    assert_eq!(
        got,
        vec![
            (0, 2.0, [1.0, 5.0, 1.0]),
            (1, 5.0, [0.0, 10.0, 0.0]),
            (0, 12.0, [5.0, 5.0, 0.0]),
            (0, 22.0, [9.0, 5.0, -1.0]),
        ]
    );
}

#[test]
fn bad_world_fields_are_refused_by_name() {
    let obj = "[[object]]\nmesh = \"m.obj\"\n";
    for (name, text, field) in [
        (
            "lookahead",
            "[manager]\nlookahead_s = -0.5\n".to_owned(),
            "manager.lookahead_s",
        ),
        (
            "lookahead-long",
            "[manager]\nlookahead_s = 600.0\n".to_owned(),
            "manager.lookahead_s",
        ),
        (
            "min-depth",
            "[manager]\nmin_depth_d = -1.0\n".to_owned(),
            "manager.min_depth_d",
        ),
        (
            "min-depth-nan",
            "[manager]\nmin_depth_d = nan\n".to_owned(),
            "manager.min_depth_d",
        ),
        (
            "bands-empty",
            "[manager]\nscale_bands = []\n".to_owned(),
            "manager.scale_bands",
        ),
        (
            "bands-order",
            "[manager]\nscale_bands = [[0.0, 0.1], [50.0, 0.2], [40.0, 0.4]]\n".to_owned(),
            "manager.scale_bands[2]",
        ),
        (
            "bands-scale",
            "[manager]\nscale_bands = [[0.0, 0.0]]\n".to_owned(),
            "manager.scale_bands[0]",
        ),
        (
            "bands-nan",
            "[manager]\nscale_bands = [[0.0, 0.1], [nan, 0.2]]\n".to_owned(),
            "manager.scale_bands[1][0]",
        ),
        (
            "bands-negative",
            "[manager]\nscale_bands = [[-1.0, 0.1]]\n".to_owned(),
            "manager.scale_bands[0]",
        ),
        (
            "bands-big",
            "[manager]\nscale_bands = [[0.0, 9.0]]\n".to_owned(),
            "manager.scale_bands[0]",
        ),
        (
            "fixed-scale",
            "[manager]\nparticle_scale_m = -0.1\n".to_owned(),
            "manager.particle_scale_m",
        ),
        (
            "step-budget",
            "[manager]\nstep_budget_ms = -14.0\n".to_owned(),
            "manager.step_budget_ms",
        ),
        (
            "step-budget-nan",
            "[manager]\nstep_budget_ms = nan\n".to_owned(),
            "manager.step_budget_ms",
        ),
        (
            "step-budget-units",
            "[manager]\nstep_budget_particle_substeps = 0\n".to_owned(),
            "manager.step_budget_particle_substeps",
        ),
        (
            "step-lag",
            "[manager]\nstep_max_lag_frames = 0\n".to_owned(),
            "manager.step_max_lag_frames",
        ),
        (
            "repeat-count",
            format!("{obj}repeat_every_s = 1.0\nrepeat_count = 0\n"),
            "object[0].repeat_count",
        ),
        (
            "repeat-every",
            format!("{obj}repeat_every_s = -1.0\n"),
            "object[0].repeat_every_s",
        ),
        (
            "repeat-step",
            format!("{obj}repeat_step_m = [0.0, inf, 0.0]\n"),
            "object[0].repeat_step_m[1]",
        ),
        (
            "rotation",
            format!("{obj}rotation_deg = [0.0, nan, 0.0]\n"),
            "object[0].rotation_deg[1]",
        ),
        (
            "patch-scale",
            "[[patch]]\nsize_m = 4.0\nparticle_scale_m = 3.0\n".to_owned(),
            "patch[0].particle_scale_m",
        ),
    ] {
        let dir = temp_dir(name);
        std::fs::write(dir.join("m.obj"), "v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n").unwrap();
        let p = write_scene(&dir, &text);
        let msg = Scene::load(&p).expect_err(name).to_string();
        assert!(!msg.contains('\n'), "not one line: {msg:?}");
        assert!(msg.contains(&format!(": {field}: ")), "{name}: {msg}");
    }
}

#[test]
fn the_experiment_scenes_parse() {
    use granterra_core::granular::experiment::{Base, ExperimentSpec};
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../scenes");
    let pour = Scene::load(&root.join("lab-pour.toml")).unwrap();
    match pour.experiment {
        Some(ExperimentSpec::Pour(p)) => {
            assert_eq!(p.granules, 800);
            assert_eq!(p.base, Base::Rough);
        }
        other => panic!("lab-pour.toml: {other:?}"),
    }
    let cyl = Scene::load(&root.join("lab-collapse-cylinder.toml")).unwrap();
    assert!(matches!(
        cyl.experiment,
        Some(ExperimentSpec::CylinderCollapse(ref c)) if c.lift_speed_m_s == Some(2.0)
    ));
    let ch = Scene::load(&root.join("lab-collapse-channel.toml")).unwrap();
    assert!(matches!(
        ch.experiment,
        Some(ExperimentSpec::ChannelCollapse(ref c)) if c.channel_width_d == Some(8.0)
    ));
}

#[test]
fn bad_experiment_fields_are_refused_by_name() {
    let msg = load_err("exp-kind", "[experiment]\nkind = \"avalanche\"\n");
    assert!(msg.contains("experiment"), "{msg}");
    assert!(msg.contains("avalanche"), "{msg}");
    let msg = load_err(
        "exp-unknown",
        "[experiment]\nkind = \"pour\"\ngranuls = 10\n",
    );
    assert!(msg.contains("granuls"), "{msg}");
    let msg = load_err("exp-zero", "[experiment]\nkind = \"pour\"\ngranules = 0\n");
    assert!(msg.contains(": experiment.granules: "), "{msg}");
    let msg = load_err(
        "exp-nan",
        "[experiment]\nkind = \"cylinder-collapse\"\nfill_height_d = nan\n",
    );
    assert!(msg.contains(": experiment.fill_height_d: "), "{msg}");
    let msg = load_err(
        "exp-width",
        "[experiment]\nkind = \"cylinder-collapse\"\nchannel_width_d = 6.0\n",
    );
    assert!(msg.contains("experiment.channel_width_d"), "{msg}");
    let msg = load_err(
        "exp-huge",
        "[experiment]\nkind = \"channel-collapse\"\ncolumn_d = 1000.0\nfill_height_d = 1000.0\n",
    );
    assert!(msg.contains("1,000,000 granules"), "{msg}");
    let msg = load_err(
        "exp-blocks",
        "[experiment]\nkind = \"pour\"\n[[block]]\nshape = \"cylinder\"\ncenter = [0.0, 0.0]\nradius_m = 1.0\nheight_m = 1.0\nparticle_scale_m = 0.1\n",
    );
    assert!(msg.contains("no [[block]]"), "{msg}");
}

#[test]
fn an_object_the_run_never_drops_is_refused() {
    let dir = temp_dir("spawn-late");
    std::fs::write(dir.join("m.obj"), "v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n").unwrap();
    let p = write_scene(
        &dir,
        "[[object]]\nmesh = \"m.obj\"\nspawn_at_s = 12.0\n[run]\nseconds = 10.0\n",
    );
    let msg = Scene::load(&p).unwrap_err().to_string();
    assert!(msg.contains(": object[0].spawn_at_s: "), "{msg}");
    assert!(msg.contains("past the end of the run"), "{msg}");
    let ok = write_scene(
        &dir,
        "[[object]]\nmesh = \"m.obj\"\nspawn_at_s = 9.5\n[run]\nseconds = 10.0\n",
    );
    Scene::load(&ok).unwrap();
}

#[test]
fn an_animation_must_lie_in_the_run_and_have_sane_frames() {
    let ok = "[run]\nseconds = 30.0\n[run.animation]\nfrom_s = 1.0\nto_s = 25.0\n";
    let dir = temp_dir("animation");
    let s = Scene::load(&write_scene(&dir, ok)).unwrap();
    let a = s.run.animation.expect("the table is read");
    assert_eq!(
        (a.from_s, a.to_s, a.every_frames, a.width, a.delay_ms),
        (1.0, 25.0, 25, 480, 100)
    );
    // Frame k ends at 0.02 (k + 1) s: frame 50 is the first in the stretch on the step, 25
    // lies before it, 1250 after it, 60 off the step.
    assert!(a.takes(50, 1.02) && a.takes(75, 1.52));
    assert!(!a.takes(25, 0.52) && !a.takes(1250, 25.02) && !a.takes(60, 1.22));
    assert!(
        Scene::load(&write_scene(&dir, "[run]\n"))
            .unwrap()
            .run
            .animation
            .is_none()
    );
    for (text, field) in [
        ("from_s = -1.0", "run.animation.from_s"),
        ("from_s = 5.0\nto_s = 5.0", "run.animation.to_s"),
        ("to_s = 51.0", "run.animation.to_s"),
        ("every_frames = 0", "run.animation.every_frames"),
        (
            "every_frames = 1\nto_s = 50.0",
            "run.animation.every_frames",
        ),
        ("width = 8", "run.animation.width"),
        ("delay_ms = 0", "run.animation.delay_ms"),
        ("fps = 10", "fps"),
    ] {
        let msg = load_err(
            field,
            &format!("[run]\nseconds = 50.0\n[run.animation]\n{text}\n"),
        );
        assert!(msg.contains(field), "{text}: {msg}");
    }
}
