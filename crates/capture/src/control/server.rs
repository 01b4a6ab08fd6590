//! The `gaitd` side of the control channel: a listener that hands each
//! request to a handler and writes its answer. Runs on the daemon's main
//! (control) thread; capture runs on its own threads and never waits for it.

use super::{ControlError, Request, Response, parse_request};
use gaitrig_core::error::chain;
use std::io::{BufRead, BufReader, Write};
use std::os::unix::net::{UnixListener, UnixStream};
use std::path::{Path, PathBuf};
use std::time::Duration;
use tracing::{debug, warn};

/// Longest request line accepted, bytes.
const MAX_REQUEST: usize = 64 * 1024;

/// A bound control socket. The socket file is removed on drop.
#[derive(Debug)]
pub struct ControlServer {
    listener: UnixListener,
    path: PathBuf,
}

impl ControlServer {
    /// Binds the socket, replacing a stale socket file but refusing to steal
    /// one that a running daemon still listens on.
    pub fn bind(path: &Path) -> Result<ControlServer, ControlError> {
        let p = path.to_path_buf();
        if path.exists() {
            if UnixStream::connect(path).is_ok() {
                return Err(ControlError::InUse { path: p });
            }
            std::fs::remove_file(path).map_err(|source| ControlError::Io {
                what: "remove stale",
                source,
                path: p.clone(),
            })?;
        }
        if let Some(dir) = path.parent()
            && !dir.as_os_str().is_empty()
        {
            std::fs::create_dir_all(dir).map_err(|source| ControlError::Io {
                what: "create directory",
                source,
                path: p.clone(),
            })?;
        }
        let listener =
            UnixListener::bind(path).map_err(|source| ControlError::Io { what: "bind", source, path: p.clone() })?;
        listener.set_nonblocking(true).map_err(|source| ControlError::Io { what: "setup", source, path: p.clone() })?;
        Ok(ControlServer { listener, path: p })
    }

    /// The socket path.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// The listener (for permission changes by the appliance code).
    pub fn listener(&self) -> &UnixListener {
        &self.listener
    }

    /// Waits up to `wait` for one connection and serves it with `handle`.
    /// `admit` may refuse a peer (the stream is closed without an answer).
    /// Returns whether a request was served.
    pub fn serve_one(
        &self,
        wait: Duration,
        admit: &mut dyn FnMut(&UnixStream) -> bool,
        handle: &mut dyn FnMut(Request) -> Response,
    ) -> bool {
        let stream = match self.accept(wait) {
            Some(s) => s,
            None => return false,
        };
        if !admit(&stream) {
            return false;
        }
        let _ = stream.set_nonblocking(false);
        let _ = stream.set_read_timeout(Some(Duration::from_secs(5)));
        let _ = stream.set_write_timeout(Some(Duration::from_secs(5)));
        let mut reader = BufReader::new((&stream).take_limited());
        let mut line = String::new();
        let resp = match reader.read_line(&mut line) {
            Ok(0) => return false,
            Ok(_) => match parse_request(line.trim()) {
                Ok(req) => {
                    debug!(?req, "control request");
                    handle(req)
                }
                Err(e) => Response::error(chain(&e)),
            },
            Err(e) => Response::error(format!("cannot read request: {e}")),
        };
        match serde_json::to_string(&resp) {
            Ok(mut s) => {
                s.push('\n');
                if let Err(e) = (&stream).write_all(s.as_bytes()) {
                    warn!("control client went away before the answer: {e}");
                }
            }
            Err(e) => warn!("cannot encode control answer: {e}"),
        }
        true
    }

    fn accept(&self, wait: Duration) -> Option<UnixStream> {
        use std::os::fd::AsFd;
        let mut fds = [nix::poll::PollFd::new(self.listener.as_fd(), nix::poll::PollFlags::POLLIN)];
        let ms = wait.as_millis().min(i32::MAX as u128) as i32;
        match nix::poll::poll(&mut fds, nix::poll::PollTimeout::try_from(ms).unwrap_or(nix::poll::PollTimeout::MAX)) {
            Ok(n) if n > 0 => self.listener.accept().ok().map(|(s, _)| s),
            _ => None,
        }
    }
}

impl Drop for ControlServer {
    fn drop(&mut self) {
        let _ = std::fs::remove_file(&self.path);
    }
}

/// Limits how much a client can make us read.
trait TakeLimited: std::io::Read + Sized {
    fn take_limited(self) -> std::io::Take<Self> {
        self.take(MAX_REQUEST as u64)
    }
}
impl<R: std::io::Read> TakeLimited for R {}
