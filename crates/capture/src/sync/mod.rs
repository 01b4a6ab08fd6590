//! Sync: framesets on the rig tick, the trigger box, and the sync flash.
//!
//! - [`flashsync`]: `gaitctl sync` in flash mode: fire, collect frames, measure offsets.
//! - [`simbox`]: the synthetic rig's simulated trigger box on a pty, and its LED.
//! - [`align`]: phase alignment by restarting streams (`gaitctl sync --align-phase`).
//! - [`assemble`]: the pure frameset assembler (tick, tolerance, invariants).
//! - [`publish`]: the iceoryx2 services `<prefix>/frameset` and `<prefix>/trigger`.
//! - [`stats`]: completeness and skew distributions for `gaitctl status`.
//! - [`trigger`]: the trigger box line protocol, its clock mapping and serial I/O.
//! - [`tap`]: the [`FramesetAssembler`](tap::FramesetAssembler) frame tap and its `sync` thread.

pub mod align;
pub mod assemble;
pub mod flashsync;
pub mod publish;
pub mod simbox;
pub mod stats;
pub mod tap;
pub mod trigger;

/// Errors of the sync module.
#[derive(Debug, thiserror::Error)]
pub enum SyncError {
    /// An assembler setting breaks an invariant.
    #[error("sync setting {field}: {message}")]
    Config {
        /// The setting.
        field: &'static str,
        /// What is wrong.
        message: String,
    },
    /// A frameset could not be published.
    #[error("cannot publish frameset: {message} (service {service})")]
    Publish {
        /// The service or channel.
        service: String,
        /// What went wrong.
        message: String,
    },
    /// The sync thread could not be started or reached.
    #[error("sync thread: {message}")]
    Thread {
        /// What went wrong.
        message: String,
    },
    /// A line from the trigger box did not parse.
    #[error("trigger box sent {line:?}: {message}")]
    Protocol {
        /// The line.
        line: String,
        /// What is wrong.
        message: String,
    },
    /// Serial I/O with the trigger box failed.
    #[error("trigger box: {message}: {}", path.display())]
    Serial {
        /// What went wrong.
        message: String,
        /// The tty.
        path: std::path::PathBuf,
    },
    /// Flash rendering or detection failed for a camera.
    #[error("camera {camera}: sync flash: {message}")]
    Flash {
        /// Camera id.
        camera: String,
        /// What went wrong.
        message: String,
    },
}
