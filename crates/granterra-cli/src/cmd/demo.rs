//! `granterra demo`: the embedded default scene (a dune field with a camera path), in a window
//! where a display exists, else headless under out/demo/.

use std::path::Path;

use anyhow::Result;
use granterra_core::scene::Scene;

use super::run::RunFlags;
use super::view::view_or_headless;

/// The embedded default scene.
pub const DEFAULT_SCENE: &str = include_str!("../default_scene.toml");

/// `granterra demo [flags]`: takes the flags of `run`.
#[derive(Debug, clap::Args)]
pub struct DemoArgs {
    #[command(flatten)]
    pub flags: RunFlags,
}

/// The embedded default scene, parsed (named `demo`).
pub fn default_scene() -> Result<Scene> {
    Ok(Scene::parse(
        DEFAULT_SCENE,
        Path::new("demo.toml"),
        Path::new("."),
    )?)
}

/// Entry point of `granterra demo`.
pub fn main(args: DemoArgs) -> Result<()> {
    view_or_headless(default_scene()?, &args.flags, "demo")
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_default_scene_parses_with_a_camera_path() {
        let s = default_scene().unwrap();
        assert_eq!(s.name(), "demo");
        assert!(s.camera.path.len() >= 2);
        assert!(s.terrain.generate.is_some());
        assert!(s.run.seconds <= s.camera.path_duration() as f64 + 1e-6);
    }
}
