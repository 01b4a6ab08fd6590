//! The `gaitctl` side of the control channel: [`request`] sends one request
//! and reads its answer; [`done`], [`status`] and [`sync_flash`] also check
//! that the answer is the kind the request asks for and turn the daemon's
//! error answers into [`ControlError::Refused`].

use super::{ControlError, Request, Response, ResponseBody, encode_request, parse_response};
use crate::daemon::{Outcome, Status};
use crate::sync::flashsync::FlashSyncReport;
use std::io::{BufRead, BufReader, Write};
use std::os::unix::net::UnixStream;
use std::path::Path;
use std::time::Duration;

/// Longest answer line accepted, bytes (a status of a large rig is a few tens of KiB).
const MAX_ANSWER: u64 = 16 << 20;

/// Sends one request and waits for the answer.
pub fn request(socket: &Path, req: &Request, timeout: Duration) -> Result<Response, ControlError> {
    let path = socket.to_path_buf();
    let stream = UnixStream::connect(socket).map_err(|e| match e.kind() {
        std::io::ErrorKind::NotFound | std::io::ErrorKind::ConnectionRefused => {
            ControlError::NotRunning { path: path.clone() }
        }
        std::io::ErrorKind::PermissionDenied => ControlError::PermissionDenied { path: path.clone() },
        _ => ControlError::Io { what: "connect", source: e, path: path.clone() },
    })?;
    let io = |what: &'static str| {
        let path = path.clone();
        move |source| ControlError::Io { what, source, path }
    };
    stream.set_read_timeout(Some(timeout)).map_err(io("setup"))?;
    stream.set_write_timeout(Some(timeout)).map_err(io("setup"))?;
    let mut line = encode_request(req);
    line.push('\n');
    (&stream).write_all(line.as_bytes()).map_err(io("write"))?;
    let mut reader = BufReader::new(std::io::Read::take(&stream, MAX_ANSWER));
    let mut answer = String::new();
    let n = reader.read_line(&mut answer).map_err(io("read"))?;
    if n == 0 {
        // The daemon closed without answering: that is how it refuses a peer.
        return Err(ControlError::PermissionDenied { path });
    }
    parse_response(answer.trim()).map_err(|source| ControlError::Protocol { source, path })
}

fn unexpected(req: &Request, socket: &Path) -> ControlError {
    ControlError::UnexpectedAnswer { request: req.cmd(), path: socket.to_path_buf() }
}

/// Sends a request answered by `done` (start, stop, shutdown, restart_camera).
pub fn done(socket: &Path, req: &Request, timeout: Duration) -> Result<Outcome, ControlError> {
    match request(socket, req, timeout)?.body {
        ResponseBody::Done { changed, message } => Ok(Outcome { changed, message }),
        ResponseBody::Error { message } => Err(ControlError::Refused { message }),
        _ => Err(unexpected(req, socket)),
    }
}

/// The daemon's status.
pub fn status(socket: &Path, timeout: Duration) -> Result<Status, ControlError> {
    match request(socket, &Request::Status, timeout)?.body {
        ResponseBody::Status { status } => Ok(*status),
        ResponseBody::Error { message } => Err(ControlError::Refused { message }),
        _ => Err(unexpected(&Request::Status, socket)),
    }
}

/// Runs a flash sync ([`Request::SyncFlash`]) and returns its report.
pub fn sync_flash(
    socket: &Path,
    count: Option<u32>,
    dry_run: bool,
    timeout: Duration,
) -> Result<FlashSyncReport, ControlError> {
    let req = Request::SyncFlash { count, dry_run };
    match request(socket, &req, timeout)?.body {
        ResponseBody::FlashSync { report } => Ok(*report),
        ResponseBody::Error { message } => Err(ControlError::Refused { message }),
        _ => Err(unexpected(&req, socket)),
    }
}
