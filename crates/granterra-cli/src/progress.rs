//! The progress bar of long headless runs (hidden when stderr is not a terminal).

use std::io::IsTerminal;

use indicatif::{ProgressBar, ProgressDrawTarget, ProgressStyle};

/// Runs shorter than this many frames get no bar.
pub const MIN_FRAMES_FOR_BAR: u64 = 250;

/// A bar over `total` frames on stderr, or a hidden one for short runs and non-terminals.
pub fn frames_bar(total: u64, label: &str) -> ProgressBar {
    if total < MIN_FRAMES_FOR_BAR || !std::io::stderr().is_terminal() {
        return ProgressBar::hidden();
    }
    let bar = ProgressBar::with_draw_target(Some(total), ProgressDrawTarget::stderr());
    if let Ok(style) = ProgressStyle::with_template(
        "{msg} [{bar:40.cyan/blue}] {pos}/{len} frames, {per_sec}, eta {eta}",
    ) {
        bar.set_style(style.progress_chars("=> "));
    }
    bar.set_message(label.to_owned());
    bar
}
