//! Frame taps: how in-process consumers (the recorder, frameset assembly,
//! undistortion) see every frame without ever slowing capture.
//!
//! A capture thread calls [`FrameTap::frame`] for each frame right after it
//! has published it to shared memory. Implementations must return at once:
//! copy what they need into preallocated storage and hand it to their own
//! thread through a bounded queue; when that queue or storage is full they
//! drop the frame for themselves and count it. They must never block, lock a
//! contended mutex, allocate per frame, or panic.
//!
//! ```
//! use gaitrig_core::tap::FrameTap;
//! use gaitrig_core::frame::FrameHeader;
//! use std::sync::atomic::{AtomicU64, Ordering};
//! #[derive(Debug, Default)]
//! struct Count(AtomicU64);
//! impl FrameTap for Count {
//!     fn name(&self) -> &str { "count" }
//!     fn frame(&self, _h: &FrameHeader, payload: &[u8]) {
//!         self.0.fetch_add(payload.len() as u64, Ordering::Relaxed);
//!     }
//! }
//! let c = Count::default();
//! c.frame(&FrameHeader::new("cam0", 0), &[1, 2, 3]);
//! assert_eq!(c.0.load(Ordering::Relaxed), 3);
//! ```

pub mod status;

pub use status::TapStatus;

use crate::config::RigConfig;
use crate::frame::FrameHeader;
use crate::frameset::Frameset;
use serde::{Deserialize, Serialize};
use std::path::PathBuf;
use std::sync::Arc;

/// Any error, boxed, kept as the source of a tap's error.
pub type BoxError = Box<dyn std::error::Error + Send + Sync + 'static>;

/// An in-process consumer of published frames; see the module docs.
pub trait FrameTap: Send + Sync + std::fmt::Debug {
    /// A short name for logs and status.
    fn name(&self) -> &str;
    /// Sees one published frame; must not block.
    fn frame(&self, header: &FrameHeader, payload: &[u8]);
    /// Capture of all cameras has stopped; flush and finish in the background.
    fn capture_stopped(&self) {}
    /// The run this tap was made for did not start (a later tap factory
    /// failed, or no camera started): undo what the tap created, e.g. an
    /// empty recording file.
    fn start_failed(&self) {}
    /// The cameras' timestamp offsets changed (`gaitctl sync`), by rig index.
    fn offsets_changed(&self, _offsets: &crate::clock::CameraOffsets) {}
    /// The tap's counters for `gaitctl status`, if it has any.
    fn status(&self) -> Option<TapStatus> {
        None
    }
}

/// What a run records and which taps it gets (the control protocol's
/// `start` request).
#[derive(Debug, Clone, Default, Serialize, Deserialize, PartialEq)]
pub struct StartOptions {
    /// Record the run to this MCAP file.
    #[serde(default)]
    pub record: Option<PathBuf>,
}

/// A tap of a run could not be started (e.g. its recording not opened).
#[derive(Debug, thiserror::Error)]
#[error("cannot start {what}")]
pub struct TapError {
    /// Which tap.
    pub what: String,
    /// Why.
    #[source]
    pub source: BoxError,
}

impl TapError {
    /// `what` could not be started because of `source`.
    pub fn new(what: impl Into<String>, source: impl Into<BoxError>) -> TapError {
        TapError { what: what.into(), source: source.into() }
    }
}

/// Builds the taps of a run from its start options and the running rig
/// configuration; the composition root registers one per kind of tap.
pub type TapFactory = Box<dyn Fn(&StartOptions, &RigConfig) -> Result<Vec<Arc<dyn FrameTap>>, TapError> + Send>;

/// A frameset could not be passed on.
#[derive(Debug, thiserror::Error)]
#[error("cannot publish frameset on {service}")]
pub struct SinkError {
    /// The service or channel.
    pub service: String,
    /// Why.
    #[source]
    pub source: BoxError,
}

/// Where assembled framesets go (iceoryx2 `<prefix>/frameset`, the
/// recording, a channel in tests).
pub trait FramesetSink {
    /// Passes one frameset on.
    fn publish(&mut self, fs: &Frameset) -> Result<(), SinkError>;
}
