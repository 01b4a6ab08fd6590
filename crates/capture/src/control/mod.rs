//! The control channel between `gaitctl` and `gaitd`: one JSON request per
//! line on a Unix stream socket, answered by one JSON response line.
//!
//! Protocol version [`PROTOCOL_VERSION`]. Every response carries it; a client
//! refuses a daemon that speaks another version.
//!
//! ```
//! use gaitrig_capture::control::{Request, Response};
//! let line = serde_json::to_string(&Request::Start { record: None }).unwrap();
//! assert_eq!(line, r#"{"cmd":"start","record":null}"#);
//! let r: Request = serde_json::from_str(r#"{"cmd":"stop"}"#).unwrap();
//! assert_eq!(r, Request::Stop);
//! let ok = Response::done(true, "capturing from 7 cameras");
//! assert!(serde_json::to_string(&ok).unwrap().contains("\"changed\":true"));
//! ```

pub mod auth;
pub mod client;
pub mod server;

use crate::daemon::Status;
use serde::{Deserialize, Serialize};
use std::path::PathBuf;

/// The protocol version.
pub const PROTOCOL_VERSION: u32 = 1;

/// A request to the daemon.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "cmd", rename_all = "snake_case")]
pub enum Request {
    /// Start capture on all cameras, optionally recording.
    Start {
        /// Record to this MCAP file.
        #[serde(default)]
        record: Option<PathBuf>,
    },
    /// Stop capture.
    Stop,
    /// Report status.
    Status,
    /// Stop capture and exit the daemon.
    Shutdown,
    /// Restart one camera's stream (it picks a new exposure phase); `gaitctl sync --align-phase`.
    RestartCamera {
        /// Camera id.
        camera: String,
    },
    /// Start recording to `record` (or stop recording, with none) while
    /// capturing, without restarting the streams, so the cameras keep the
    /// exposure phases `gaitctl sync --align-phase` gave them.
    Record {
        /// Record to this MCAP file; none: stop recording.
        #[serde(default)]
        record: Option<PathBuf>,
    },
    /// `gaitctl sync`: fire the trigger box's flash, measure every camera's
    /// timestamp offset, write them to the rig file and apply them (unless
    /// `dry_run`). Answered by [`ResponseBody::FlashSync`].
    SyncFlash {
        /// Flashes to fire (default: the trigger box's `flash.count`).
        #[serde(default)]
        count: Option<u32>,
        /// Measure only: write and apply nothing.
        #[serde(default)]
        dry_run: bool,
    },
}

/// The daemon's answer.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Response {
    /// [`PROTOCOL_VERSION`].
    pub protocol: u32,
    /// What happened.
    #[serde(flatten)]
    pub body: ResponseBody,
}

/// The body of an answer.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "result", rename_all = "snake_case")]
pub enum ResponseBody {
    /// Done (or nothing to do, with `changed = false`).
    Done {
        /// Whether anything changed.
        changed: bool,
        /// A plain sentence for the operator.
        message: String,
    },
    /// The status.
    Status {
        /// The snapshot.
        status: Box<Status>,
    },
    /// The result of [`Request::SyncFlash`].
    FlashSync {
        /// Per camera offsets and the flashes fired.
        report: Box<crate::sync::flashsync::FlashSyncReport>,
    },
    /// The request failed.
    Error {
        /// Why, in plain words.
        message: String,
    },
}

impl Response {
    /// A `Done` answer.
    pub fn done(changed: bool, message: impl Into<String>) -> Response {
        Response { protocol: PROTOCOL_VERSION, body: ResponseBody::Done { changed, message: message.into() } }
    }
    /// An `Error` answer.
    pub fn error(message: impl Into<String>) -> Response {
        Response { protocol: PROTOCOL_VERSION, body: ResponseBody::Error { message: message.into() } }
    }
    /// A `FlashSync` answer.
    pub fn flash_sync(report: crate::sync::flashsync::FlashSyncReport) -> Response {
        Response { protocol: PROTOCOL_VERSION, body: ResponseBody::FlashSync { report: Box::new(report) } }
    }
    /// A `Status` answer.
    pub fn status(status: Status) -> Response {
        Response { protocol: PROTOCOL_VERSION, body: ResponseBody::Status { status: Box::new(status) } }
    }
}

/// Errors of the control channel.
#[derive(Debug, thiserror::Error)]
pub enum ControlError {
    /// Nobody listens on the socket.
    #[error("gaitd is not running (nothing listens on the control socket): {path}")]
    NotRunning {
        /// The socket path.
        path: PathBuf,
    },
    /// The socket refused us.
    #[error(
        "permission denied on the control socket; ask an administrator to add you to the group `gaitrig` \
         (sudo usermod -aG gaitrig $USER, then log in again): {path}"
    )]
    PermissionDenied {
        /// The socket path.
        path: PathBuf,
    },
    /// Another daemon already listens on the socket.
    #[error("another gaitd already listens on the control socket: {path}")]
    InUse {
        /// The socket path.
        path: PathBuf,
    },
    /// I/O on the socket failed.
    #[error("control socket {what}: {source}: {path}")]
    Io {
        /// What we were doing.
        what: &'static str,
        /// The error.
        source: std::io::Error,
        /// The socket path.
        path: PathBuf,
    },
    /// The peer sent something that is not the protocol.
    #[error("control protocol error ({detail}): {path}")]
    Protocol {
        /// What was wrong.
        detail: String,
        /// The socket path.
        path: PathBuf,
    },
}
