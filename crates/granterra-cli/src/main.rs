//! The `granterra` binary: `run`, `view`, `demo` and `bench`.
//!
//! Every failure ends in one line on stderr, `error: <file or field>: <problem>`, and exit code
//! 1; a command line that does not parse exits with 2 (clap's usage message).

mod cmd;
mod interrupt;
mod output;
mod plots;
mod progress;

use std::process::ExitCode;

use clap::{Parser, Subcommand};

/// Real-time large-scale granular terrain.
#[derive(Debug, Parser)]
#[command(name = "granterra", version, about, propagate_version = true)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// Run a scene: headless (offscreen frames, metrics, plots) or simulation only.
    Run(cmd::run::RunArgs),
    /// Open a scene in a window with a fly camera (headless run where there is no display).
    View(cmd::view::ViewArgs),
    /// The embedded default scene: a window where a display exists, else a headless run
    /// writing under out/demo/.
    Demo(cmd::demo::DemoArgs),
    /// Benchmarks: the clipmap renderer (the paper's Table 1) and the DEM stepper.
    Bench(cmd::bench::BenchArgs),
    /// Conversions alone: heightmap to particles, particles to heightmap, mesh to particles.
    Convert(cmd::convert::ConvertArgs),
}

/// The system allocator, counted: metrics.csv's `heap_bytes`.
#[global_allocator]
static ALLOCATOR: granterra_core::metrics::CountingAllocator =
    granterra_core::metrics::CountingAllocator;

fn main() -> ExitCode {
    ensure_runtime_dir();
    fix_mmap_threshold();
    install_panic_hook();
    let cli = Cli::parse();
    let result = match cli.command {
        Command::Run(args) => cmd::run::main(args),
        Command::View(args) => cmd::view::main(args),
        Command::Demo(args) => cmd::demo::main(args),
        Command::Bench(args) => cmd::bench::main(args),
        Command::Convert(args) => cmd::convert::main(args),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {}", one_line(&format!("{e:#}")));
            if e.downcast_ref::<interrupt::Interrupted>().is_some() {
                ExitCode::from(interrupt::EXIT_CODE)
            } else {
                ExitCode::from(1)
            }
        }
    }
}

/// Outside a login session (a container, a root shell, CI) `XDG_RUNTIME_DIR` is unset, and
/// the Vulkan driver's Wayland probe prints a line about it on stderr at every instance. There
/// is no Wayland display to find then; a private runtime folder in the temporary folder
/// (mode 0700, owned by this user, as the XDG base directory specification asks of one)
/// keeps stderr to what the program says.
#[allow(unsafe_code)]
fn ensure_runtime_dir() {
    if std::env::var_os("XDG_RUNTIME_DIR").is_some() {
        return;
    }
    let Some(dir) = private_runtime_dir() else {
        return;
    };
    // SAFETY: called first in `main`, before any thread of this process exists, so nothing
    // reads the environment concurrently.
    unsafe { std::env::set_var("XDG_RUNTIME_DIR", dir) };
}

/// `$TMPDIR/granterra-runtime-<uid>`, created with mode 0700 where missing; `None` where it
/// cannot be made or is not this user's own private folder.
#[cfg(unix)]
fn private_runtime_dir() -> Option<std::path::PathBuf> {
    use std::os::unix::fs::{DirBuilderExt, MetadataExt, PermissionsExt};
    // /proc/self belongs to the process's user.
    let uid = std::fs::metadata("/proc/self").ok()?.uid();
    let dir = std::env::temp_dir().join(format!("granterra-runtime-{uid}"));
    let _ = std::fs::DirBuilder::new().mode(0o700).create(&dir);
    let meta = std::fs::symlink_metadata(&dir).ok()?;
    (meta.is_dir() && meta.uid() == uid && meta.permissions().mode() & 0o077 == 0).then_some(dir)
}

#[cfg(not(unix))]
fn private_runtime_dir() -> Option<std::path::PathBuf> {
    None
}

/// glibc raises its mmap threshold each time a large mapped block is freed (up to 32 MiB);
/// after that, large blocks come from the heap, and their pages stay with the process once
/// freed. A long run allocates a simulation at every lease and a depth image at every
/// revert, so it then holds 40-60 MB more than it uses, swinging (docs/soak.md). A fixed
/// threshold of 128 KiB (glibc's initial one) keeps large blocks mapped, returned at free.
#[cfg(all(target_os = "linux", target_env = "gnu"))]
#[allow(unsafe_code)]
fn fix_mmap_threshold() {
    // SAFETY: `mallopt` takes two integers and sets a parameter of the allocator; called in
    // `main` before any other thread exists. A refusal (return 0) leaves glibc's default.
    unsafe {
        libc::mallopt(libc::M_MMAP_THRESHOLD, 128 * 1024);
    }
}

#[cfg(not(all(target_os = "linux", target_env = "gnu")))]
fn fix_mmap_threshold() {}

/// Hands the pages of freed heap memory back to the system. glibc keeps them with the process
/// (in every thread's arena, between blocks still in use), so a run whose live heap stays
/// flat (metrics.csv's `heap_bytes`) still grows in resident memory as patches come and go
/// (docs/soak.md). A world run calls this after a frame in which a patch changed state.
#[cfg(all(target_os = "linux", target_env = "gnu"))]
#[allow(unsafe_code)]
pub(crate) fn release_free_pages() {
    // SAFETY: `malloc_trim` takes the padding to keep and walks glibc's arenas under their
    // locks; it is safe to call from any thread at any time.
    unsafe {
        libc::malloc_trim(0);
    }
}

#[cfg(not(all(target_os = "linux", target_env = "gnu")))]
pub(crate) fn release_free_pages() {}

/// Joins a possibly multi-line message into one line.
fn one_line(s: &str) -> String {
    s.lines()
        .map(str::trim)
        .filter(|l| !l.is_empty())
        .collect::<Vec<_>>()
        .join("; ")
}

/// A panic (a bug, never bad input) still ends in one line on stderr.
fn install_panic_hook() {
    std::panic::set_hook(Box::new(|info| {
        let msg = info
            .payload()
            .downcast_ref::<&str>()
            .map(|s| s.to_string())
            .or_else(|| info.payload().downcast_ref::<String>().cloned())
            .unwrap_or_else(|| "panic".to_owned());
        let place = info
            .location()
            .map(|l| format!(" at {}:{}", l.file(), l.line()))
            .unwrap_or_default();
        eprintln!("error: internal error{place}: {}", one_line(&msg));
    }));
}
