//! `granterra demo`: the embedded default scene (objects dropping onto a dune field, their
//! patches going through the whole cycle, reverts included, within two minutes), in a window
//! where a display exists, else headless under out/demo/.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result};
use granterra_core::scene::Scene;

use granterra_gpu::context::is_software_adapter;
use granterra_gpu::{ContextOptions, GpuContext};

use super::run::RunFlags;
use super::scenario::Backend;
use super::view::view_or_headless;

/// The embedded default scene.
pub const DEFAULT_SCENE: &str = include_str!("../default_scene.toml");

/// `granterra demo [flags]`: takes the flags of `run`.
#[derive(Debug, clap::Args)]
pub struct DemoArgs {
    #[command(flatten)]
    pub flags: RunFlags,
}

/// The meshes the default scene names, embedded so the binary runs from anywhere.
const MODELS: [(&str, &str); 2] = [
    (
        "barrel.obj",
        include_str!("../../../../assets/models/barrel.obj"),
    ),
    (
        "bunny.obj",
        include_str!("../../../../assets/models/bunny.obj"),
    ),
];

/// The folder the default scene's meshes are read from: the repository's assets/models when
/// the binary runs where it was built, else a copy of the embedded meshes in the temporary
/// folder.
fn models_dir() -> Result<PathBuf> {
    let repo = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../assets/models");
    if MODELS.iter().all(|(name, _)| repo.join(name).is_file()) {
        return Ok(repo);
    }
    let dir = std::env::temp_dir().join("granterra-demo-models");
    std::fs::create_dir_all(&dir)
        .with_context(|| format!("{}: cannot create the folder", dir.display()))?;
    for (name, text) in MODELS {
        let p = dir.join(name);
        if std::fs::read_to_string(&p).ok().as_deref() != Some(text) {
            std::fs::write(&p, text)
                .with_context(|| format!("{}: cannot write the demo mesh", p.display()))?;
        }
    }
    Ok(dir)
}

/// The embedded default scene, parsed (named `demo`).
pub fn default_scene() -> Result<Scene> {
    Ok(Scene::parse(
        DEFAULT_SCENE,
        Path::new("demo.toml"),
        &models_dir()?,
    )?)
}

/// The fraction of the default scene's particles the demo runs where the CPU steps its
/// patches (no hardware GPU, or `--backend cpu`), unless `--shrink` is given: the 90 s demo
/// then completes in a few minutes on two cores.
pub const CPU_SHRINK: f32 = 0.1;

/// Entry point of `granterra demo`.
pub fn main(args: DemoArgs) -> Result<()> {
    let mut flags = args.flags;
    if flags.shrink.is_none() && !steps_on_a_hardware_gpu(flags.backend) {
        flags.shrink = Some(CPU_SHRINK);
        println!(
            "no hardware GPU steps the patches: the demo runs {CPU_SHRINK} of its particles on \
             the CPU (--shrink 1 for full size)"
        );
    }
    view_or_headless(default_scene()?, &flags, "demo")
}

/// Whether `backend` steps the patches on a hardware GPU: `gpu` always (the user asked for
/// it), `auto` where a hardware adapter opens, `cpu` never.
fn steps_on_a_hardware_gpu(backend: Backend) -> bool {
    match backend {
        Backend::Gpu => true,
        Backend::Cpu => false,
        // Only the adapter is looked at: the run opens its device itself.
        Backend::Auto => GpuContext::probe(&ContextOptions::default())
            .is_some_and(|info| !is_software_adapter(&info)),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_default_scene_is_lively_and_reverts_within_two_minutes() {
        let s = default_scene().unwrap();
        assert_eq!(s.name(), "demo");
        assert!(s.camera.path.len() >= 2);
        assert!(s.terrain.generate.is_some());
        assert!(s.run.seconds <= s.camera.path_duration() as f64 + 1e-6);
        assert!(s.run.seconds <= 120.0);
        // Objects keep dropping all along the run.
        let mut times: Vec<f32> = s.object_spawns().iter().map(|o| o.time_s).collect();
        times.sort_by(f32::total_cmp);
        assert!(times.len() >= 20);
        assert!(times.windows(2).all(|w| w[1] - w[0] <= 5.0));
        assert!(f64::from(*times.last().unwrap()) > s.run.seconds - 10.0);
        // The first patch can revert well within the run (settle, fade, rest, revert).
        let m = &s.manager.settings;
        assert!(f64::from(times[0] + 3.0) + m.conversion.fade_in_s + m.revert.after_s < 60.0);
        assert!(s.objects.iter().all(|o| o.mesh.is_file()));
    }
}
