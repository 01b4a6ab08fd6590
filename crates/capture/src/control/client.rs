//! The `gaitctl` side of the control channel.

use super::{ControlError, PROTOCOL_VERSION, Request, Response};
use std::io::{BufRead, BufReader, Write};
use std::os::unix::net::UnixStream;
use std::path::Path;
use std::time::Duration;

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
    let mut line =
        serde_json::to_string(req).map_err(|e| ControlError::Protocol { detail: e.to_string(), path: path.clone() })?;
    line.push('\n');
    (&stream).write_all(line.as_bytes()).map_err(io("write"))?;
    let mut reader = BufReader::new(&stream);
    let mut answer = String::new();
    let n = reader.read_line(&mut answer).map_err(io("read"))?;
    if n == 0 {
        // The daemon closed without answering: that is how it refuses a peer.
        return Err(ControlError::PermissionDenied { path });
    }
    let resp: Response = serde_json::from_str(answer.trim())
        .map_err(|e| ControlError::Protocol { detail: format!("unreadable answer: {e}"), path: path.clone() })?;
    if resp.protocol != PROTOCOL_VERSION {
        return Err(ControlError::Protocol {
            detail: format!("daemon speaks protocol {}, this gaitctl speaks {PROTOCOL_VERSION}", resp.protocol),
            path,
        });
    }
    Ok(resp)
}
