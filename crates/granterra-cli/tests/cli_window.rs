//! The window (`granterra demo` / `view`) with a world scene, under a virtual X display
//! (`xvfb-run`, Debian's `xvfb`) on whatever adapter the display offers (lavapipe here): the
//! window opens (no headless fall-back), the world steps and draws, it closes itself after
//! `--seconds`, and `--screenshot` saves its last frame.
//!
//! Skips with a notice where `xvfb-run` is missing, unless `GRANTERRA_REQUIRE_GPU=1` (CI
//! installs it).

mod common;

use std::process::Command;

use common::*;

fn xvfb_available() -> bool {
    let found = Command::new("xvfb-run")
        .arg("--help")
        .output()
        .is_ok_and(|o| o.status.success() || !o.stdout.is_empty() || !o.stderr.is_empty());
    if !found {
        assert_ne!(
            std::env::var("GRANTERRA_REQUIRE_GPU").as_deref(),
            Ok("1"),
            "GRANTERRA_REQUIRE_GPU=1 but xvfb-run is not installed (apt-get install xvfb)"
        );
        eprintln!("skipped: xvfb-run is not installed");
    }
    found
}

#[test]
fn demo_window_draws_the_world_and_saves_its_last_frame() {
    if !xvfb_available() {
        return;
    }
    let dir = fresh_dir("window", "demo");
    let shot = dir.join("last.png");
    let o = Command::new("xvfb-run")
        .args(["-a", "-s", "-screen 0 640x360x24"])
        .arg(env!("CARGO_BIN_EXE_granterra"))
        .args([
            "demo",
            "--backend",
            "cpu",
            "--shrink",
            "0.1",
            "--seconds",
            "4",
            "--width",
            "640",
            "--height",
            "360",
            "--screenshot",
        ])
        .arg(&shot)
        .current_dir(&dir)
        .output()
        .expect("xvfb-run runs");
    let out = ok(&o);
    assert!(
        !out.contains("headless"),
        "the window fell back to a headless run:\n{out}"
    );
    let line = out
        .lines()
        .find(|l| l.starts_with("window closed:"))
        .unwrap_or_else(|| panic!("no closing line:\n{out}"));
    // "window closed: N frames drawn in S s (F fps), T s simulated, ..."
    let frames: u64 = line
        .split_whitespace()
        .nth(2)
        .and_then(|w| w.parse().ok())
        .unwrap_or_else(|| panic!("frames in {line}"));
    assert!(frames >= 2, "{line}");
    assert!(line.contains("objects:"), "a world scene's line: {line}");
    let img = image::open(&shot)
        .unwrap_or_else(|e| panic!("{}: {e}", shot.display()))
        .to_rgb8();
    assert_eq!(img.dimensions(), (640, 360));
    // Sky above, sand below: the top rows are bluer than the bottom rows.
    let mean = |rows: std::ops::Range<u32>| {
        let (mut r, mut b, mut n) = (0.0f64, 0.0f64, 0.0f64);
        for y in rows {
            for x in 0..640 {
                let p = img.get_pixel(x, y).0;
                r += f64::from(p[0]);
                b += f64::from(p[2]);
                n += 1.0;
            }
        }
        (r / n, b / n)
    };
    let (top_r, top_b) = mean(0..10);
    let (bot_r, bot_b) = mean(350..360);
    assert!(top_b > top_r, "sky at the top: r {top_r:.0} b {top_b:.0}");
    assert!(
        bot_r > bot_b,
        "sand at the bottom: r {bot_r:.0} b {bot_b:.0}"
    );

    // An existing screenshot is not overwritten without --force.
    let before = std::fs::read(&shot).unwrap();
    let o = Command::new("xvfb-run")
        .args(["-a", "-s", "-screen 0 640x360x24"])
        .arg(env!("CARGO_BIN_EXE_granterra"))
        .args(["demo", "--backend", "cpu", "--seconds", "1", "--screenshot"])
        .arg(&shot)
        .current_dir(&dir)
        .output()
        .expect("xvfb-run runs");
    assert!(!o.status.success());
    let err = stderr(&o);
    assert!(err.contains("--force"), "{err}");
    assert_eq!(std::fs::read(&shot).unwrap(), before);
}
