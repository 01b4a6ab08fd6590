//! Camera sources: the one narrow trait every camera hides behind.
//!
//! A [`FrameSource`] is one camera: [`open`](FrameSource::open) it, then
//! [`start`](FrameSource::start) streaming, take frames with
//! [`next`](FrameSource::next), and [`stop`](FrameSource::stop). `next` lends
//! the frame's bytes until the following call, so a V4L2 source can hand out
//! its mmap buffer and a replay source its memory map, with no copy; the
//! capture thread copies them once, into a loaned shared-memory sample.
//!
//! Implementations live in the layers that own their hardware: the synthetic
//! rig's cameras (`gaitrig-sim`, the rendered digital actor), replay of a
//! recording (`gaitrig-record`) and V4L2, real or emulated UVC cameras
//! (`gaitrig-capture`); [`conformance`] is the suite each one passes.
//! Driver timestamps are converted to [`MonoNs`](crate::clock::MonoNs) inside each source, in one
//! place; everything downstream sees only `FrameMeta::capture`.
//!
//! ```
//! use gaitrig_core::source::{FrameSource, SourceError};
//! use std::time::Duration;
//! fn drain(src: &mut dyn FrameSource, n: usize) -> Result<u64, SourceError> {
//!     src.open()?;
//!     src.start()?;
//!     let mut bytes = 0;
//!     for _ in 0..n {
//!         let frame = src.next(Duration::from_millis(500))?;
//!         bytes += frame.data.len() as u64;
//!     }
//!     src.stop()?;
//!     Ok(bytes)
//! }
//! ```

pub mod conformance;
pub mod mjpeg;

use crate::frame::FrameMeta;
use std::time::Duration;

/// What a source reports about itself when opened.
#[derive(Debug, Clone, PartialEq)]
pub struct SourceInfo {
    /// The configured camera id.
    pub camera_id: String,
    /// Negotiated width, px.
    pub width: u32,
    /// Negotiated height, px.
    pub height: u32,
    /// Negotiated V4L2 fourcc.
    pub fourcc: u32,
    /// Nominal frame period, ns.
    pub frame_period_ns: u64,
    /// A human description (driver, card, file...).
    pub description: String,
    /// Flags every frame of this source carries (see `publish::header::flags`).
    pub flags: u32,
}

/// A frame lent by a source until its next call.
#[derive(Debug)]
pub struct Frame<'a> {
    /// Metadata.
    pub meta: FrameMeta,
    /// The payload exactly as the camera sent it (already cut to `bytesused`).
    pub data: &'a [u8],
}

/// Any error, boxed, kept as the source of a [`SourceError`].
pub type BoxError = Box<dyn std::error::Error + Send + Sync + 'static>;

/// Errors of camera sources. Each names the camera.
#[derive(Debug, thiserror::Error)]
pub enum SourceError {
    /// No frame arrived in time.
    #[error("camera {camera}: no frame within {waited_ms} ms")]
    Timeout {
        /// Camera id.
        camera: String,
        /// How long we waited.
        waited_ms: u64,
    },
    /// The device went away (unplugged, ENODEV).
    #[error("camera {camera}: device disconnected ({call}: {source})")]
    Disconnected {
        /// Camera id.
        camera: String,
        /// What was being done (`open`, `VIDIOC_DQBUF`, ...).
        call: &'static str,
        /// What the driver or the device lookup said.
        source: BoxError,
    },
    /// The source has no more frames (end of a recording).
    #[error("camera {camera}: end of stream")]
    EndOfStream {
        /// Camera id.
        camera: String,
    },
    /// A frame arrived damaged (driver error flag, undecodable JPEG); it is
    /// skipped and counted, and the stream goes on.
    #[error("camera {camera}: frame {sequence} is corrupt ({reason}), skipped")]
    Corrupt {
        /// Camera id.
        camera: String,
        /// Its sequence number.
        sequence: u64,
        /// What is wrong with it.
        #[source]
        reason: BoxError,
    },
    /// A call in the wrong state (e.g. `next` before `start`).
    #[error("camera {camera}: {call} called while {state}")]
    State {
        /// Camera id.
        camera: String,
        /// The call.
        call: &'static str,
        /// The state it was in.
        state: &'static str,
    },
    /// The source could not be prepared (render, open, negotiate); the
    /// message is the source's own.
    #[error("camera {camera}: {message}")]
    Setup {
        /// Camera id.
        camera: String,
        /// What went wrong.
        message: String,
    },
    /// What the source stands on failed (its recording, its renderer).
    #[error("camera {camera}: {what}: {source}")]
    Backend {
        /// Camera id.
        camera: String,
        /// What was being done.
        what: &'static str,
        /// The error.
        source: BoxError,
    },
    /// An I/O error, with the path it concerns.
    #[error("camera {camera}: {call}: {source}: {path}")]
    Io {
        /// Camera id.
        camera: String,
        /// What was being done (`open`, `VIDIOC_S_FMT`, ...).
        call: &'static str,
        /// The underlying error.
        source: std::io::Error,
        /// The file or device.
        path: std::path::PathBuf,
    },
}

/// One camera behind a narrow interface. See the module docs.
pub trait FrameSource: Send {
    /// The configured camera id.
    fn camera_id(&self) -> &str;
    /// Opens the device (or prepares frames) and negotiates the format.
    fn open(&mut self) -> Result<SourceInfo, SourceError>;
    /// Starts streaming.
    fn start(&mut self) -> Result<(), SourceError>;
    /// Waits up to `timeout` for the next frame and lends it.
    fn next(&mut self, timeout: Duration) -> Result<Frame<'_>, SourceError>;
    /// Stops streaming; `start` may be called again.
    fn stop(&mut self) -> Result<(), SourceError>;
}
