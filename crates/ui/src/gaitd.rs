//! Talking to gaitd: the control protocol (the same requests as `gaitctl`,
//! with the same rights) with a timeout on every call, the status poller
//! that keeps the page model fresh, and the phase-alignment job.
//!
//! Each call runs the blocking client ([`gaitrig_capture::control::client`])
//! on tokio's blocking pool with its socket timeouts, under an outer
//! `tokio::time::timeout` a second longer: a gaitd that hangs costs the
//! screen one blocked thread until the socket timeout, never a hung page.
//!
//! ```
//! use gaitrig_ui::gaitd::recording_path;
//! let dir = std::path::Path::new("/var/lib/gaitrig/recordings");
//! assert_eq!(recording_path(dir, Some("trial-7"), 0).unwrap(), dir.join("trial-7.mcap"));
//! assert_eq!(recording_path(dir, None, 1_797_193_800_000_000_000).unwrap(), dir.join("trial-20261213-203000.mcap"));
//! assert!(recording_path(dir, Some("../etc/passwd"), 0).is_err());
//! ```

use crate::view::{ActionView, AlignView, Poll};
use gaitrig_capture::control::{ControlError, Request, ResponseBody, client};
use gaitrig_capture::daemon::Status;
use gaitrig_capture::sync::align::{AlignStep, PhaseAligner};
use gaitrig_capture::sync::stats::SyncStatus;
use std::path::{Path, PathBuf};
use std::time::Duration;

/// Why a call to gaitd did not give an answer.
#[derive(Debug, thiserror::Error)]
pub enum CallError {
    /// The control channel failed (not running, permission, I/O, protocol).
    #[error(transparent)]
    Control(#[from] ControlError),
    /// No answer within the timeout.
    #[error("gaitd did not answer within {0:.1} s")]
    Timeout(f64),
    /// gaitd answered with an error.
    #[error("{0}")]
    Refused(String),
    /// gaitd answered something else than this request expects.
    #[error("unexpected answer from gaitd to a {0} request")]
    Unexpected(&'static str),
    /// The blocking task died.
    #[error("the control call was cancelled")]
    Cancelled,
}

impl CallError {
    /// The poll outcome this error means.
    pub fn poll(&self) -> Poll {
        match self {
            CallError::Control(ControlError::NotRunning { .. }) => Poll::NotRunning(self.to_string()),
            CallError::Control(ControlError::PermissionDenied { .. }) => Poll::NoAccess(self.to_string()),
            _ => Poll::Failed(self.to_string()),
        }
    }

    /// The HTTP status for a request that failed this way.
    pub fn http_status(&self) -> u16 {
        match self {
            CallError::Control(ControlError::NotRunning { .. }) => 503,
            CallError::Control(ControlError::PermissionDenied { .. }) => 502,
            CallError::Timeout(_) => 504,
            CallError::Refused(_) => 409,
            _ => 502,
        }
    }
}

/// gaitd's control socket and the timeouts to use.
#[derive(Debug, Clone)]
pub struct GaitdClient {
    /// The control socket.
    pub socket: PathBuf,
    /// Timeout of a status request.
    pub status_timeout: Duration,
    /// Timeout of a start, stop or restart request.
    pub action_timeout: Duration,
}

impl GaitdClient {
    /// Sends one request, waiting at most `timeout`.
    pub async fn call(&self, req: Request, timeout: Duration) -> Result<ResponseBody, CallError> {
        let socket = self.socket.clone();
        let task = tokio::task::spawn_blocking(move || client::request(&socket, &req, timeout));
        match tokio::time::timeout(timeout + Duration::from_secs(1), task).await {
            Err(_) => Err(CallError::Timeout(timeout.as_secs_f64())),
            Ok(Err(_)) => Err(CallError::Cancelled),
            Ok(Ok(Err(e))) => match e {
                ControlError::Io { source, .. }
                    if matches!(source.kind(), std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut) =>
                {
                    Err(CallError::Timeout(timeout.as_secs_f64()))
                }
                e => Err(CallError::Control(e)),
            },
            Ok(Ok(Ok(resp))) => match resp.body {
                ResponseBody::Error { message } => Err(CallError::Refused(message)),
                body => Ok(body),
            },
        }
    }

    /// gaitd's status.
    pub async fn status(&self) -> Result<Status, CallError> {
        match self.call(Request::Status, self.status_timeout).await? {
            ResponseBody::Status { status } => Ok(*status),
            _ => Err(CallError::Unexpected("status")),
        }
    }

    /// A start, stop or restart: gaitd's sentence.
    pub async fn act(&self, req: Request) -> Result<(bool, String), CallError> {
        let what = match &req {
            Request::Start { .. } => "start",
            Request::Stop => "stop",
            Request::RestartCamera { .. } => "restart",
            _ => "control",
        };
        match self.call(req, self.action_timeout).await? {
            ResponseBody::Done { changed, message } => Ok((changed, message)),
            _ => Err(CallError::Unexpected(what)),
        }
    }
}

/// Why a recording name was refused.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum NameError {
    /// Not a plain file name.
    #[error("a recording name is 1 to 100 letters, digits, '-', '_' or '.', not starting with '.', got {0:?}")]
    Bad(String),
}

/// The file a recording started from the screen goes to: `name` (a plain
/// file name, `.mcap` added when missing) in `dir`, or
/// `trial-YYYYmmdd-HHMMSS.mcap` (UTC) when no name is given.
pub fn recording_path(dir: &Path, name: Option<&str>, realtime_ns: i64) -> Result<PathBuf, NameError> {
    let name = match name.map(str::trim).filter(|n| !n.is_empty()) {
        Some(n) => {
            let ok = n.len() <= 100
                && !n.starts_with('.')
                && n.bytes().all(|b| b.is_ascii_alphanumeric() || matches!(b, b'-' | b'_' | b'.'));
            if !ok {
                return Err(NameError::Bad(n.chars().take(120).collect()));
            }
            if n.ends_with(".mcap") { n.to_string() } else { format!("{n}.mcap") }
        }
        None => {
            let t = gaitrig_core::calibration::utc_string(realtime_ns);
            // 2026-12-13T20:30:00Z -> 20261213-203000
            let digits: String = t.chars().filter(char::is_ascii_digit).collect();
            format!("trial-{}-{}.mcap", &digits[..8.min(digits.len())], &digits[8.min(digits.len())..])
        }
    };
    Ok(dir.join(name))
}

/// The frameset assembly's status in a gaitd status.
pub fn sync_status(s: &Status) -> Option<SyncStatus> {
    crate::view::Taps::of(s).sync
}

/// Progress of a phase alignment, reported after every step.
pub type AlignProgress<'a> = &'a (dyn Fn(AlignView) + Send + Sync);

/// `gaitctl sync --align-phase` from the screen: restarts the streams of
/// cameras whose exposure phase is off the rig tick until each is within
/// `tolerance_ms`, at most `max_restarts` per camera and `timeout` in all.
pub async fn align_phase(
    gaitd: &GaitdClient,
    tolerance_ms: f64,
    max_restarts: u32,
    timeout: Duration,
    progress: AlignProgress<'_>,
) -> AlignView {
    let done = |aligned, restarts, message: String| AlignView::Done { aligned, restarts, message };
    let st = match gaitd.status().await {
        Ok(s) => s,
        Err(e) => return done(false, 0, format!("cannot ask gaitd: {e}")),
    };
    if !st.capturing {
        return done(false, 0, "the rig is not capturing; start it first".into());
    }
    let Some(sync) = sync_status(&st) else {
        return done(false, 0, "gaitd runs no frameset assembly".into());
    };
    let ids: Vec<String> = st.cameras.iter().map(|c| c.id.clone()).collect();
    let mut aligner = PhaseAligner::new(ids.len(), (tolerance_ms * 1e6) as u64, max_restarts);
    let mut expect: Vec<u64> = sync.cameras.iter().map(|c| c.restarts).collect();
    expect.resize(ids.len(), 0);
    let t0 = tokio::time::Instant::now();
    let outcome = loop {
        if t0.elapsed() > timeout {
            break AlignStep::GaveUp((0..ids.len()).collect());
        }
        progress(AlignView::Running { restarts: aligner.total_restarts(), elapsed_s: t0.elapsed().as_secs_f64() });
        tokio::time::sleep(Duration::from_millis(300)).await;
        let s = match gaitd.status().await {
            Ok(s) => s,
            Err(e) => return done(false, aligner.total_restarts(), format!("gaitd went away while aligning: {e}")),
        };
        if !s.capturing {
            return done(false, aligner.total_restarts(), "capture stopped while aligning".into());
        }
        let Some(sync) = sync_status(&s) else { continue };
        let phases: Vec<Option<i64>> = (0..ids.len())
            .map(|i| {
                sync.cameras.get(i).and_then(|c| {
                    let fresh = c.restarts >= expect[i] && c.phase_samples >= 12;
                    fresh.then(|| c.phase_us.map(|p| (p * 1e3) as i64)).flatten()
                })
            })
            .collect();
        match aligner.step(&phases) {
            AlignStep::Restart(list) => {
                for i in list {
                    if let Err(e) = gaitd.act(Request::RestartCamera { camera: ids[i].clone() }).await {
                        return done(false, aligner.total_restarts(), format!("cannot restart camera {}: {e}", ids[i]));
                    }
                    expect[i] += 1;
                }
            }
            AlignStep::Wait => {}
            other => break other,
        }
    };
    let restarts = aligner.total_restarts();
    match outcome {
        AlignStep::Done => done(
            true,
            restarts,
            format!("every camera is within {tolerance_ms} ms of the rig tick after {restarts} restarts"),
        ),
        AlignStep::GaveUp(list) => {
            let names: Vec<&str> = list.iter().map(|&i| ids[i].as_str()).collect();
            done(false, restarts, format!("could not align {} within {tolerance_ms} ms", names.join(", ")))
        }
        _ => done(false, restarts, "phase alignment stopped unexpectedly".into()),
    }
}

/// What an action from the screen ended with, for the page.
pub fn action_view(what: &str, r: &Result<(bool, String), CallError>) -> ActionView {
    match r {
        Ok((_, m)) => ActionView { what: what.into(), ok: true, message: m.clone() },
        Err(e) => ActionView { what: what.into(), ok: false, message: e.to_string() },
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names() {
        let d = Path::new("/r");
        assert_eq!(recording_path(d, Some(" a.mcap "), 0).unwrap(), d.join("a.mcap"));
        assert_eq!(recording_path(d, Some(""), 0).unwrap(), d.join("trial-19700101-000000.mcap"));
        for bad in ["a/b", ".hidden", "x y", "ä", &"n".repeat(101), "..", "a\\b"] {
            assert!(recording_path(d, Some(bad), 0).is_err(), "{bad}");
        }
    }

    #[tokio::test]
    async fn a_missing_daemon_is_not_running_and_a_silent_one_times_out() {
        let dir = tempfile::tempdir().unwrap();
        let g = GaitdClient {
            socket: dir.path().join("none.sock"),
            status_timeout: Duration::from_millis(300),
            action_timeout: Duration::from_millis(300),
        };
        let e = g.status().await.unwrap_err();
        assert!(matches!(e.poll(), Poll::NotRunning(_)), "{e}");
        assert_eq!(e.http_status(), 503);
        // A listener that accepts and never answers.
        let path = dir.path().join("silent.sock");
        let _l = std::os::unix::net::UnixListener::bind(&path).unwrap();
        let g = GaitdClient { socket: path, ..g };
        let t0 = std::time::Instant::now();
        let e = g.status().await.unwrap_err();
        assert!(matches!(e, CallError::Timeout(_)), "{e}");
        assert!(t0.elapsed() < Duration::from_secs(3));
    }
}
