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

/// Any error, boxed, kept as the source of a [`SyncError`].
pub type BoxError = Box<dyn std::error::Error + Send + Sync + 'static>;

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
    /// The trigger box's configuration file.
    #[error(transparent)]
    TriggerConfig(#[from] gaitrig_core::config::ConfigError),
    /// A frameset or trigger event could not be published.
    #[error("cannot publish: {source} (service {service})")]
    Publish {
        /// The service or channel.
        service: String,
        /// What went wrong.
        source: BoxError,
    },
    /// A sync thread could not be spawned.
    #[error("cannot start {what}: {source}")]
    Spawn {
        /// Which thread.
        what: &'static str,
        /// The OS error.
        source: std::io::Error,
    },
    /// A sync thread did not come up, or is gone.
    #[error("sync thread: {what}")]
    Thread {
        /// What happened.
        what: &'static str,
    },
    /// The sync thread's queue did not take a message.
    #[error("sync thread: {what} not taken ({})", if *full { "queue full" } else { "thread gone" })]
    Queue {
        /// What was sent.
        what: &'static str,
        /// Full (else the thread is gone).
        full: bool,
    },
    /// A line from the trigger box did not parse.
    #[error("trigger box sent {line:?}: {message}")]
    Protocol {
        /// The line.
        line: String,
        /// What is wrong.
        message: String,
    },
    /// The trigger box did not do what it should (its own words).
    #[error("trigger box: {message}: {}", path.display())]
    Serial {
        /// What went wrong.
        message: String,
        /// The tty.
        path: std::path::PathBuf,
    },
    /// Serial I/O with the trigger box failed.
    #[error("trigger box: {what}: {source}: {}", path.display())]
    SerialIo {
        /// What was being done.
        what: &'static str,
        /// The OS error (`std::io::Error` or `nix::Error`).
        source: BoxError,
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

impl SyncError {
    /// A failed `try_send` to a sync thread.
    pub fn queue<T>(what: &'static str, e: crossbeam_channel::TrySendError<T>) -> SyncError {
        SyncError::Queue { what, full: e.is_full() }
    }
}
