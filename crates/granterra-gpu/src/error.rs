//! The error type of the GPU subsystem.

/// Errors of granterra's GPU code: adapter and device selection, validation, device loss,
/// readback, and bad renderer options.
#[derive(Debug, thiserror::Error)]
pub enum GpuError {
    /// No adapter matched the request (neither hardware nor software).
    #[error(
        "no GPU adapter found (for a software GPU install Debian's mesa-vulkan-drivers){detail}"
    )]
    NoAdapter {
        /// What wgpu said, prefixed by ": " (empty when nothing was said).
        detail: String,
    },
    /// The adapter refused to create a device.
    #[error("the adapter '{adapter}' refused to create a device: {source}")]
    RequestDevice {
        /// Name of the adapter.
        adapter: String,
        /// wgpu's reason.
        source: wgpu::RequestDeviceError,
    },
    /// The device was lost (driver reset, GPU removed, or destroyed).
    #[error("the GPU device was lost: {0}")]
    DeviceLost(String),
    /// wgpu reported a validation, internal or out-of-memory error.
    #[error("GPU error: {0}")]
    Wgpu(String),
    /// Waiting for the queue failed or timed out.
    #[error("waiting for the GPU failed: {0}")]
    Poll(#[from] wgpu::PollError),
    /// Mapping a readback buffer failed.
    #[error("reading back from the GPU failed: {0}")]
    Readback(String),
    /// A renderer option is out of range.
    #[error("invalid option {field} = {value}: {reason}")]
    InvalidOption {
        /// The option's field name (e.g. `ClipmapOptions::n`).
        field: &'static str,
        /// The offending value, as text.
        value: String,
        /// What is accepted.
        reason: &'static str,
    },
    /// An offscreen target or image has a zero or too large size.
    #[error("invalid target size {width} x {height}: {reason}")]
    InvalidSize {
        /// Width in pixels.
        width: u32,
        /// Height in pixels.
        height: u32,
        /// Why it is refused.
        reason: &'static str,
    },
    /// A terrain could not be generated or loaded.
    #[error("terrain {name}: {reason}")]
    Terrain {
        /// The terrain's name.
        name: String,
        /// What went wrong.
        reason: String,
    },
}
