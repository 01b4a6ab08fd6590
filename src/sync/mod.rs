//! Sync: framesets on the rig tick, the trigger box, and the sync flash.
//!
//! - [`assemble`]: the pure frameset assembler (tick, tolerance, invariants).
//! - [`frameset`]: the versioned `#[repr(C)]` [`Frameset`](frameset::Frameset) record.
//! - [`stats`]: completeness and skew distributions for `gaitctl status`.

pub mod assemble;
pub mod frameset;
pub mod stats;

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
}
