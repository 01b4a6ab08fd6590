//! The control channel between `gaitctl` and `gaitd`: one JSON request per
//! line on a Unix stream socket, answered by one JSON response line.
//!
//! Protocol version [`PROTOCOL_VERSION`]. Every request and every response
//! carries it (`"protocol": 2`). The daemon answers a request of another
//! version (or of none: a gaitctl older than version 2) with an error in
//! the shape every version reads; a client refuses an answer of another
//! version before it reads anything else, so a mismatch of gaitctl and gaitd
//! fails with both versions named, never with a misread answer.
//! [`parse_request`] and [`parse_response`] are the only parsers of the
//! wire; they never panic on any input.
//!
//! ```
//! use gaitrig_capture::control::{encode_request, parse_request, parse_response, Request, Response, PROTOCOL_VERSION};
//! let line = encode_request(&Request::Start { record: None });
//! assert_eq!(line, r#"{"protocol":2,"cmd":"start","record":null}"#);
//! assert_eq!(parse_request(&line).unwrap(), Request::Start { record: None });
//! // A request without a version comes from an older gaitctl.
//! assert!(parse_request(r#"{"cmd":"stop"}"#).unwrap_err().to_string().contains("this gaitd speaks 2"));
//! let ok = Response::done(true, "capturing from 7 cameras");
//! let answer = serde_json::to_string(&ok).unwrap();
//! assert!(answer.contains("\"changed\":true"));
//! assert_eq!(parse_response(&answer).unwrap(), ok);
//! ```

pub mod auth;
pub mod client;
pub mod server;

use crate::daemon::Status;
use serde::{Deserialize, Serialize};
use std::path::PathBuf;

/// The protocol version: 2 since tap status is typed ([`TapStatus`]) and
/// requests carry the version.
///
/// [`TapStatus`]: gaitrig_core::tap::TapStatus
pub const PROTOCOL_VERSION: u32 = 2;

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

impl Request {
    /// The command's name on the wire (`"start"`, `"status"`, ...).
    pub fn cmd(&self) -> &'static str {
        match self {
            Request::Start { .. } => "start",
            Request::Stop => "stop",
            Request::Status => "status",
            Request::Shutdown => "shutdown",
            Request::RestartCamera { .. } => "restart_camera",
            Request::Record { .. } => "record",
            Request::SyncFlash { .. } => "sync_flash",
        }
    }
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

/// What is wrong with a line of the protocol.
#[derive(Debug, thiserror::Error)]
pub enum ProtocolError {
    /// The line is not JSON of the protocol (or not of this request or answer kind).
    #[error("unknown or malformed {what}")]
    Malformed {
        /// `request` or `answer`.
        what: &'static str,
        /// The parser's error.
        #[source]
        source: serde_json::Error,
    },
    /// A request from a client of another version, or of none (older than version 2).
    #[error(
        "gaitctl speaks control protocol {}, this gaitd speaks {ours}: use the gaitctl of the same release",
        peer.map_or_else(|| "1 (no version in its request)".to_string(), |v| v.to_string())
    )]
    ClientVersion {
        /// The client's version, if it sent one.
        peer: Option<u32>,
        /// Ours.
        ours: u32,
    },
    /// An answer from a daemon of another version.
    #[error("gaitd speaks control protocol {peer}, this gaitctl speaks {ours}: use the gaitctl of the same release")]
    DaemonVersion {
        /// The daemon's version.
        peer: u32,
        /// Ours.
        ours: u32,
    },
}

/// Only the version of a line, whatever else it holds.
#[derive(Debug, Deserialize)]
struct Version {
    protocol: Option<u32>,
}

#[derive(Debug, Serialize)]
struct RequestLine<'a> {
    protocol: u32,
    #[serde(flatten)]
    request: &'a Request,
}

/// One request line (without the newline), with the version.
pub fn encode_request(req: &Request) -> String {
    // A Request holds only strings, paths, numbers and booleans: it always serialises.
    serde_json::to_string(&RequestLine { protocol: PROTOCOL_VERSION, request: req }).unwrap_or_default()
}

/// Reads one request line: first its version, then the request.
pub fn parse_request(line: &str) -> Result<Request, ProtocolError> {
    let malformed = |source| ProtocolError::Malformed { what: "request", source };
    let v: Version = serde_json::from_str(line).map_err(malformed)?;
    if v.protocol != Some(PROTOCOL_VERSION) {
        return Err(ProtocolError::ClientVersion { peer: v.protocol, ours: PROTOCOL_VERSION });
    }
    serde_json::from_str(line).map_err(malformed)
}

/// Reads one answer line: first its version, then the answer.
pub fn parse_response(line: &str) -> Result<Response, ProtocolError> {
    let malformed = |source| ProtocolError::Malformed { what: "answer", source };
    let v: Version = serde_json::from_str(line).map_err(malformed)?;
    match v.protocol {
        Some(PROTOCOL_VERSION) => serde_json::from_str(line).map_err(malformed),
        // Every version's answers carry one; an answer without it is not the protocol.
        None => serde_json::from_str::<Response>(line).map_err(malformed),
        Some(peer) => Err(ProtocolError::DaemonVersion { peer, ours: PROTOCOL_VERSION }),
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
    #[error("control socket {what}: {path}")]
    Io {
        /// What we were doing.
        what: &'static str,
        /// The error.
        #[source]
        source: std::io::Error,
        /// The socket path.
        path: PathBuf,
    },
    /// The peer sent something that is not the protocol, or another version of it.
    #[error("control protocol: {path}")]
    Protocol {
        /// What was wrong.
        #[source]
        source: ProtocolError,
        /// The socket path.
        path: PathBuf,
    },
    /// The daemon answered the request with an error.
    #[error("gaitd: {message}")]
    Refused {
        /// Its message (the daemon's error chain, formatted there).
        message: String,
    },
    /// The daemon answered with another kind of answer than the request asks for.
    #[error("unexpected answer to {request}: {path}")]
    UnexpectedAnswer {
        /// The request's command.
        request: &'static str,
        /// The socket path.
        path: PathBuf,
    },
}
