//! What the CLI's end-to-end test files share: running the binary in a folder of its own and
//! reading what it printed.
#![allow(dead_code)] // each test file uses its own subset

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

/// The binary under test.
pub fn bin() -> Command {
    Command::new(env!("CARGO_BIN_EXE_granterra"))
}

/// A fresh, empty folder for one test of one test file (`kind`).
pub fn fresh_dir(kind: &str, name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("granterra-{kind}-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

/// Runs the binary in `dir` without a display and with extra environment variables.
pub fn run_with(args: &[&str], dir: &Path, env: &[(&str, &str)]) -> Output {
    let mut c = bin();
    c.args(args)
        .current_dir(dir)
        .env_remove("DISPLAY")
        .env_remove("WAYLAND_DISPLAY");
    for (k, v) in env {
        c.env(k, v);
    }
    c.output().expect("the binary runs")
}

/// Runs the binary in `dir` without a display.
pub fn run(args: &[&str], dir: &Path) -> Output {
    run_with(args, dir, &[])
}

/// Standard output as text.
pub fn stdout(o: &Output) -> String {
    String::from_utf8_lossy(&o.stdout).into_owned()
}

/// Standard error as text.
pub fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

/// Asserts success; returns standard output.
pub fn ok(o: &Output) -> String {
    assert!(
        o.status.success(),
        "exit {:?}; stderr: {}",
        o.status.code(),
        stderr(o)
    );
    stdout(o)
}

/// Exit code 1 and exactly one `error: …` line on stderr (lavapipe's loader line aside),
/// without a panic; returns the line.
pub fn one_line_error(o: &Output) -> String {
    let err = stderr(o);
    assert_eq!(o.status.code(), Some(1), "exit code; stderr: {err}");
    let lines: Vec<&str> = err
        .lines()
        .filter(|l| !l.trim().is_empty() && !l.contains("XDG_RUNTIME_DIR"))
        .collect();
    assert_eq!(lines.len(), 1, "not one line on stderr: {err:?}");
    let line = lines[0];
    assert!(line.starts_with("error: "), "{line}");
    assert!(
        !line.contains("panicked") && !line.contains("internal error"),
        "{line}"
    );
    line.to_owned()
}
