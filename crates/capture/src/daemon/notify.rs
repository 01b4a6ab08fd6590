//! Talking to systemd: `sd_notify(3)` over `$NOTIFY_SOCKET`, and the watchdog
//! supervisor that pings systemd only while every capture thread makes
//! progress.
//!
//! # The protocol
//!
//! Under `Type=notify` systemd passes `NOTIFY_SOCKET`, the address of a Unix
//! datagram socket: a path (`/run/systemd/notify`) or, when it starts with
//! `@`, an abstract socket name. Each datagram is newline-separated
//! `KEY=VALUE` assignments ([`format_message`]): `READY=1` once the service is
//! up, `STATUS=` a one-line human summary, `WATCHDOG=1` keep-alive pings,
//! `STOPPING=1` on shutdown, `RELOADING=1` around a reload. With
//! `WatchdogSec=` systemd also sets `WATCHDOG_USEC` (and `WATCHDOG_PID`, the
//! process it is meant for), read by [`watchdog_period`]. Outside systemd
//! [`Notifier::from_env`] gives a disabled notifier whose sends do nothing.
//!
//! # The watchdog rule
//!
//! Each capture thread bumps its progress counter (`CameraStats::progress`)
//! every time its loop turns: a frame, a frame timeout, an idle tick, a
//! reopen attempt; anything but hanging. The supervisor ([`spawn_watchdog`])
//! wakes every half watchdog period, reads every counter through a probe and
//! asks [`judge`]: only if every thread that was already present at the
//! previous check has advanced does it send `WATCHDOG=1`. One stuck thread
//! therefore stops the pings, and systemd restarts the daemon after
//! `WatchdogSec` (the last ping comes at most half a period after the stall,
//! so systemd acts at most 1.5 periods after it). Threads that appeared since
//! the last check get one interval of grace; threads that ended are
//! forgotten. Capture never waits on the watchdog: it only bumps an atomic.
//!
//! ```
//! use gaitrig_capture::daemon::notify::{format_message, judge, NotifyState, ThreadProgress, Verdict};
//! let msg = format_message(&[NotifyState::Ready, NotifyState::Status("7 cameras streaming".into())]);
//! assert_eq!(msg, "READY=1\nSTATUS=7 cameras streaming\n");
//!
//! let at = |c0, c1| vec![
//!     ThreadProgress { id: 0, name: "cap-cam0".into(), count: c0 },
//!     ThreadProgress { id: 1, name: "cap-cam1".into(), count: c1 },
//! ];
//! assert_eq!(judge(&at(10, 20), &at(11, 25)), Verdict::Ping);
//! // cam1 is stuck:
//! assert_eq!(judge(&at(11, 25), &at(12, 25)), Verdict::Withhold { stalled: vec!["cap-cam1".into()] });
//! ```

use super::Status;
use super::stats::{CameraState, CameraStats};
use gaitrig_core::clock::{MonoNs, SharedClock};
use std::ffi::OsStr;
use std::io;
use std::os::linux::net::SocketAddrExt;
use std::os::unix::ffi::OsStrExt;
use std::os::unix::net::{SocketAddr, UnixDatagram};
use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::thread::JoinHandle;
use std::time::Duration;

/// The environment variable with the service manager's socket.
pub const NOTIFY_SOCKET_ENV: &str = "NOTIFY_SOCKET";
/// The environment variable with the watchdog period in microseconds.
pub const WATCHDOG_USEC_ENV: &str = "WATCHDOG_USEC";
/// The environment variable with the PID the watchdog is meant for.
pub const WATCHDOG_PID_ENV: &str = "WATCHDOG_PID";

/// Errors of service-manager notification.
#[derive(Debug, thiserror::Error)]
pub enum NotifyError {
    /// `NOTIFY_SOCKET` is neither an absolute path nor an `@abstract` name.
    #[error("{NOTIFY_SOCKET_ENV} must be an absolute path or an @abstract socket name: {value:?}")]
    BadAddress {
        /// The variable's value.
        value: String,
    },
    /// The socket address could not be formed (too long, embedded NUL...).
    #[error("{NOTIFY_SOCKET_ENV} is not a usable socket address: {source}: {value:?}")]
    Address {
        /// The OS error.
        source: io::Error,
        /// The variable's value.
        value: String,
    },
    /// The client datagram socket could not be created.
    #[error("cannot create a datagram socket for {NOTIFY_SOCKET_ENV}: {source}")]
    Socket {
        /// The OS error.
        source: io::Error,
    },
    /// Sending the datagram failed.
    #[error("cannot notify the service manager: {source}: {target}")]
    Send {
        /// The OS error.
        source: io::Error,
        /// The socket address, as given in `NOTIFY_SOCKET`.
        target: String,
    },
    /// `WATCHDOG_USEC` is not a positive integer.
    #[error("{WATCHDOG_USEC_ENV} must be a positive number of microseconds, got {value:?}")]
    BadWatchdogUsec {
        /// The variable's value.
        value: String,
    },
    /// The supervisor thread could not be started.
    #[error("cannot start the watchdog thread: {source}")]
    Spawn {
        /// The OS error.
        source: io::Error,
    },
}

/// One `sd_notify` assignment.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum NotifyState {
    /// `READY=1`: start-up is complete.
    Ready,
    /// `RELOADING=1`: the configuration is being reloaded (send `Ready` after).
    Reloading,
    /// `STOPPING=1`: the service is shutting down.
    Stopping,
    /// `WATCHDOG=1`: the keep-alive ping.
    Watchdog,
    /// `STATUS=...`: a one-line summary (newlines are replaced by spaces).
    Status(String),
    /// `ERRNO=n`: the errno-style reason of a failure.
    Errno(i32),
}

/// Formats assignments as one notification datagram (`KEY=VALUE\n` each).
///
/// A status is forced onto one line, so a caller cannot inject assignments.
pub fn format_message(states: &[NotifyState]) -> String {
    let mut out = String::new();
    for s in states {
        match s {
            NotifyState::Ready => out.push_str("READY=1\n"),
            NotifyState::Reloading => out.push_str("RELOADING=1\n"),
            NotifyState::Stopping => out.push_str("STOPPING=1\n"),
            NotifyState::Watchdog => out.push_str("WATCHDOG=1\n"),
            NotifyState::Status(text) => {
                out.push_str("STATUS=");
                out.extend(text.chars().map(|c| if c == '\n' || c == '\r' { ' ' } else { c }));
                out.push('\n');
            }
            NotifyState::Errno(e) => {
                out.push_str(&format!("ERRNO={e}\n"));
            }
        }
    }
    out
}

/// Where `NOTIFY_SOCKET` points.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum NotifyTarget {
    /// A socket file.
    Path(PathBuf),
    /// A Linux abstract socket name (without the leading `@`).
    Abstract(Vec<u8>),
}

/// Parses the value of `NOTIFY_SOCKET`.
pub fn parse_notify_socket(value: &OsStr) -> Result<NotifyTarget, NotifyError> {
    let bytes = value.as_bytes();
    match bytes.first() {
        Some(b'/') => Ok(NotifyTarget::Path(PathBuf::from(value))),
        Some(b'@') if bytes.len() > 1 => Ok(NotifyTarget::Abstract(bytes[1..].to_vec())),
        _ => Err(NotifyError::BadAddress { value: value.to_string_lossy().into_owned() }),
    }
}

/// Parses the watchdog environment: `Some(period)` if the watchdog is on and
/// meant for `my_pid` (systemd sets `WATCHDOG_PID`; a child that inherited
/// the variables must not ping), `None` when it is off.
pub fn watchdog_period(usec: Option<&str>, pid: Option<&str>, my_pid: u32) -> Result<Option<Duration>, NotifyError> {
    let Some(usec) = usec else { return Ok(None) };
    if let Some(pid) = pid
        && pid.trim().parse::<u32>().ok() != Some(my_pid)
    {
        return Ok(None);
    }
    match usec.trim().parse::<u64>() {
        Ok(u) if u > 0 && u < u64::MAX => Ok(Some(Duration::from_micros(u))),
        _ => Err(NotifyError::BadWatchdogUsec { value: usec.to_owned() }),
    }
}

/// Reads the watchdog period of this process from the environment.
pub fn watchdog_period_from_env() -> Result<Option<Duration>, NotifyError> {
    let usec = std::env::var(WATCHDOG_USEC_ENV).ok();
    let pid = std::env::var(WATCHDOG_PID_ENV).ok();
    watchdog_period(usec.as_deref(), pid.as_deref(), std::process::id())
}

/// Sends notifications to the service manager; a no-op when not under one.
#[derive(Debug)]
pub struct Notifier {
    inner: Option<Connected>,
}

#[derive(Debug)]
struct Connected {
    socket: UnixDatagram,
    addr: SocketAddr,
    display: String,
}

impl Notifier {
    /// A notifier that sends nothing (not running under systemd).
    pub fn disabled() -> Notifier {
        Notifier { inner: None }
    }

    /// From `NOTIFY_SOCKET`: disabled when the variable is unset or empty.
    pub fn from_env() -> Result<Notifier, NotifyError> {
        match std::env::var_os(NOTIFY_SOCKET_ENV) {
            Some(v) if !v.is_empty() => Notifier::to_address(&v),
            _ => Ok(Notifier::disabled()),
        }
    }

    /// A notifier for an explicit `NOTIFY_SOCKET`-style address.
    pub fn to_address(value: &OsStr) -> Result<Notifier, NotifyError> {
        let display = value.to_string_lossy().into_owned();
        let addr = match parse_notify_socket(value)? {
            NotifyTarget::Path(p) => SocketAddr::from_pathname(&p),
            NotifyTarget::Abstract(name) => SocketAddr::from_abstract_name(&name),
        }
        .map_err(|source| NotifyError::Address { source, value: display.clone() })?;
        let socket = UnixDatagram::unbound().map_err(|source| NotifyError::Socket { source })?;
        Ok(Notifier { inner: Some(Connected { socket, addr, display }) })
    }

    /// Whether notifications go anywhere.
    pub fn is_enabled(&self) -> bool {
        self.inner.is_some()
    }

    /// Sends one datagram with these assignments.
    pub fn notify(&self, states: &[NotifyState]) -> Result<(), NotifyError> {
        let Some(c) = &self.inner else { return Ok(()) };
        let msg = format_message(states);
        c.socket
            .send_to_addr(msg.as_bytes(), &c.addr)
            .map(|_| ())
            .map_err(|source| NotifyError::Send { source, target: c.display.clone() })
    }

    /// `READY=1` with a status line.
    pub fn ready(&self, status: &str) -> Result<(), NotifyError> {
        self.notify(&[NotifyState::Ready, NotifyState::Status(status.to_owned())])
    }

    /// `STATUS=` alone.
    pub fn status(&self, status: &str) -> Result<(), NotifyError> {
        self.notify(&[NotifyState::Status(status.to_owned())])
    }

    /// `WATCHDOG=1`.
    pub fn watchdog(&self) -> Result<(), NotifyError> {
        self.notify(&[NotifyState::Watchdog])
    }

    /// `STOPPING=1` with a status line.
    pub fn stopping(&self, status: &str) -> Result<(), NotifyError> {
        self.notify(&[NotifyState::Stopping, NotifyState::Status(status.to_owned())])
    }
}

/// The one-line `STATUS=` summary of a daemon status, e.g. `capturing 7/7
/// cameras (recording to /var/lib/gaitrig/recordings/t1.mcap)` or `stopped;
/// 6/7 cameras open; missing: cam3 (no such device)`.
pub fn summarize(status: &Status) -> String {
    let n = status.cameras.len();
    let streaming =
        status.cameras.iter().filter(|c| matches!(c.state, CameraState::Streaming | CameraState::Stalled)).count();
    let missing: Vec<String> = status
        .cameras
        .iter()
        .filter(|c| matches!(c.state, CameraState::Failed | CameraState::Lost))
        .map(|c| match &c.error {
            Some(e) => format!("{} ({e})", c.id),
            None => c.id.clone(),
        })
        .collect();
    let mut out = if status.capturing {
        format!("capturing {streaming}/{n} cameras")
    } else {
        format!("stopped; {}/{n} cameras open", n - missing.len())
    };
    if let Some(r) = &status.recording {
        out.push_str(&format!(" (recording to {})", r.display()));
    }
    if !missing.is_empty() {
        out.push_str(&format!("; missing: {}", missing.join(", ")));
    }
    if !status.capturing {
        out.push_str("; gaitctl start to capture");
    }
    out
}

/// The progress counters of the capture threads of a daemon, as the
/// watchdog reads them (thread names `cap-<id>`).
pub fn capture_progress(cameras: &[(String, Arc<CameraStats>)]) -> Vec<ThreadProgress> {
    cameras
        .iter()
        .enumerate()
        .map(|(i, (id, s))| ThreadProgress {
            id: i as u64,
            name: format!("cap-{id}"),
            count: s.progress.load(Ordering::Relaxed),
        })
        .collect()
}

/// One thread's progress counter at a check.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ThreadProgress {
    /// Registration id (unique for the registry's lifetime).
    pub id: u64,
    /// Thread name, e.g. `cap-cam0`.
    pub name: String,
    /// Loop turns so far.
    pub count: u64,
}

/// What the supervisor does at a check.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Verdict {
    /// Every watched thread advanced: send `WATCHDOG=1`.
    Ping,
    /// These threads made no progress since the previous check: no ping.
    Withhold {
        /// Names of the stalled threads.
        stalled: Vec<String>,
    },
}

/// The watchdog decision: `Ping` only if every thread present at both checks
/// advanced between them. New threads are given the benefit of the doubt;
/// threads that have gone are not waited for.
pub fn judge(previous: &[ThreadProgress], current: &[ThreadProgress]) -> Verdict {
    let stalled: Vec<String> = current
        .iter()
        .filter(|now| previous.iter().any(|before| before.id == now.id && before.count == now.count))
        .map(|now| now.name.clone())
        .collect();
    if stalled.is_empty() { Verdict::Ping } else { Verdict::Withhold { stalled } }
}

/// The running watchdog supervisor; stops (and is joined) on drop.
#[derive(Debug)]
pub struct WatchdogSupervisor {
    stop: Arc<AtomicBool>,
    thread: Option<JoinHandle<()>>,
}

impl WatchdogSupervisor {
    /// Stops the supervisor and waits for its thread.
    pub fn stop(mut self) {
        self.shutdown();
    }

    fn shutdown(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(t) = self.thread.take()
            && t.join().is_err()
        {
            tracing::error!("the watchdog thread panicked");
        }
    }
}

impl Drop for WatchdogSupervisor {
    fn drop(&mut self) {
        self.shutdown();
    }
}

/// The longest the supervisor sleeps before looking at its stop flag.
const STOP_POLL_NS: u64 = 50_000_000;

/// Starts the thread `watchdog` that reads `probe` every half `period` and
/// pings through `notifier` per [`judge`]. The first ping is sent at once.
/// A stall is logged at ERROR and put into `STATUS=` once, when it begins;
/// recovery is logged too.
pub fn spawn_watchdog<P>(
    notifier: Arc<Notifier>,
    period: Duration,
    probe: P,
    clock: SharedClock,
) -> Result<WatchdogSupervisor, NotifyError>
where
    P: Fn() -> Vec<ThreadProgress> + Send + 'static,
{
    let stop = Arc::new(AtomicBool::new(false));
    let stop_flag = Arc::clone(&stop);
    let interval_ns = u64::try_from(period.as_nanos() / 2).unwrap_or(u64::MAX).max(1);
    let thread = std::thread::Builder::new()
        .name("watchdog".into())
        .spawn(move || {
            let mut previous = probe();
            let mut stalled_before = false;
            if let Err(e) = notifier.watchdog() {
                tracing::warn!("{e}");
            }
            let mut next = clock.now().add_ns(interval_ns);
            while !stop_flag.load(Ordering::Relaxed) {
                let now = clock.now();
                if now < next {
                    clock.sleep_until(MonoNs(next.0.min(now.0.saturating_add(STOP_POLL_NS))));
                    continue;
                }
                next = next.add_ns(interval_ns).max(now);
                let current = probe();
                match judge(&previous, &current) {
                    Verdict::Ping => {
                        if stalled_before {
                            tracing::warn!("all capture threads make progress again; watchdog pings resumed");
                            stalled_before = false;
                        }
                        if let Err(e) = notifier.watchdog() {
                            tracing::warn!("{e}");
                        }
                    }
                    Verdict::Withhold { stalled } => {
                        if !stalled_before {
                            let line = format!(
                                "watchdog: no progress in {} for {} ms; pings withheld, systemd will restart gaitd",
                                stalled.join(", "),
                                interval_ns / 1_000_000
                            );
                            tracing::error!("{line}");
                            if let Err(e) = notifier.status(&line) {
                                tracing::warn!("{e}");
                            }
                            stalled_before = true;
                        }
                    }
                }
                previous = current;
            }
        })
        .map_err(|source| NotifyError::Spawn { source })?;
    Ok(WatchdogSupervisor { stop, thread: Some(thread) })
}

/// The test hook's environment variable: with `GAITD_DEBUG_STALL_DIR=<dir>`,
/// the capture thread of camera `X` stops making progress (parks, without
/// beating) while the file `<dir>/X` exists. Used by the watchdog test, and
/// by an engineer checking on a rig that a hung camera really gets gaitd
/// restarted. Unset, it costs nothing.
pub const DEBUG_STALL_ENV: &str = "GAITD_DEBUG_STALL_DIR";

/// The stall hook of one capture thread (see [`DEBUG_STALL_ENV`]).
#[derive(Debug, Clone)]
pub struct StallHook {
    file: PathBuf,
}

impl StallHook {
    /// The hook for `camera`, if the variable is set.
    pub fn from_env(camera: &str) -> Option<StallHook> {
        let dir = std::env::var_os(DEBUG_STALL_ENV).filter(|d| !d.is_empty())?;
        let file = PathBuf::from(dir).join(camera);
        tracing::warn!(camera, "debug stall hook armed: capture stalls while {} exists", file.display());
        Some(StallHook { file })
    }

    /// Parks the calling thread while the stall file exists (checking every
    /// 20 ms). Returns whether it parked.
    pub fn park_while_requested(&self) -> bool {
        if !self.file.exists() {
            return false;
        }
        tracing::warn!("debug stall: capture thread parks while {} exists", self.file.display());
        while self.file.exists() {
            std::thread::sleep(Duration::from_millis(20));
        }
        tracing::warn!("debug stall over: {}", self.file.display());
        true
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use gaitrig_core::clock::SystemClock;
    use proptest::prelude::*;
    use std::ffi::OsString;

    fn tp(id: u64, count: u64) -> ThreadProgress {
        ThreadProgress { id, name: format!("cap-cam{id}"), count }
    }

    #[test]
    fn notify_socket_forms() {
        assert_eq!(
            parse_notify_socket(OsStr::new("/run/systemd/notify")).unwrap(),
            NotifyTarget::Path("/run/systemd/notify".into())
        );
        assert_eq!(
            parse_notify_socket(OsStr::new("@/org/freedesktop/systemd1/notify/123")).unwrap(),
            NotifyTarget::Abstract(b"/org/freedesktop/systemd1/notify/123".to_vec())
        );
        for bad in ["", "@", "relative/sock", "vsock:2:1234"] {
            let e = parse_notify_socket(OsStr::new(bad)).unwrap_err();
            assert!(e.to_string().contains("NOTIFY_SOCKET"), "{e}");
        }
    }

    #[test]
    fn watchdog_env() {
        assert_eq!(watchdog_period(None, None, 7).unwrap(), None);
        assert_eq!(watchdog_period(Some("10000000"), None, 7).unwrap(), Some(Duration::from_secs(10)));
        assert_eq!(watchdog_period(Some("500000"), Some("7"), 7).unwrap(), Some(Duration::from_millis(500)));
        // Meant for another process: not ours to ping.
        assert_eq!(watchdog_period(Some("500000"), Some("8"), 7).unwrap(), None);
        for bad in ["0", "-1", "ten", ""] {
            let e = watchdog_period(Some(bad), None, 7).unwrap_err();
            assert!(e.to_string().contains("WATCHDOG_USEC"), "{e}");
        }
    }

    #[test]
    fn status_is_one_line() {
        let m = format_message(&[NotifyState::Status("a\nREADY=1".into()), NotifyState::Errno(5)]);
        assert_eq!(m, "STATUS=a READY=1\nERRNO=5\n");
    }

    fn recv_all(sock: &UnixDatagram) -> Vec<String> {
        sock.set_nonblocking(true).unwrap();
        let mut out = Vec::new();
        let mut buf = [0u8; 4096];
        while let Ok(n) = sock.recv(&mut buf) {
            out.push(String::from_utf8_lossy(&buf[..n]).into_owned());
        }
        out
    }

    #[test]
    fn sends_to_path_and_abstract_sockets() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("notify");
        let server = UnixDatagram::bind(&path).unwrap();
        server.set_read_timeout(Some(Duration::from_millis(200))).unwrap();
        let n = Notifier::to_address(path.as_os_str()).unwrap();
        assert!(n.is_enabled());
        n.ready("up").unwrap();
        n.watchdog().unwrap();
        assert_eq!(recv_all(&server), vec!["READY=1\nSTATUS=up\n".to_string(), "WATCHDOG=1\n".to_string()]);

        let name = format!("gaitrig-notify-test-{}", std::process::id());
        let addr = SocketAddr::from_abstract_name(name.as_bytes()).unwrap();
        let server = UnixDatagram::bind_addr(&addr).unwrap();
        server.set_read_timeout(Some(Duration::from_millis(200))).unwrap();
        let n = Notifier::to_address(&OsString::from(format!("@{name}"))).unwrap();
        n.stopping("bye").unwrap();
        assert_eq!(recv_all(&server), vec!["STOPPING=1\nSTATUS=bye\n".to_string()]);
    }

    #[test]
    fn send_error_names_the_socket() {
        let n = Notifier::to_address(OsStr::new("/nonexistent/gaitrig/notify")).unwrap();
        let e = n.watchdog().unwrap_err();
        assert!(e.to_string().ends_with("/nonexistent/gaitrig/notify"), "{e}");
        assert!(Notifier::disabled().watchdog().is_ok());
    }

    fn status_with(capturing: bool, states: &[(&str, CameraState, Option<&str>)]) -> Status {
        let cameras = states
            .iter()
            .map(|(id, st, err)| {
                let stats = CameraStats::default();
                stats.set_state(*st);
                stats.set_error(err.map(str::to_owned));
                stats.snapshot(id)
            })
            .collect();
        Status {
            rig: "t".into(),
            source: gaitrig_core::config::SourceKind::Synthetic,
            config: "/etc/gaitrig/rig.toml".into(),
            service_prefix: "gaitrig".into(),
            pid: 1,
            version: "0".into(),
            capturing,
            capturing_for_s: None,
            started_realtime_ns: None,
            recording: capturing.then(|| PathBuf::from("/var/lib/gaitrig/recordings/t1.mcap")),
            runs: 0,
            cameras,
            taps: Default::default(),
        }
    }

    #[test]
    fn summaries_are_one_plain_line() {
        let s = status_with(
            false,
            &[("cam0", CameraState::Idle, None), ("cam1", CameraState::Failed, Some("no such device"))],
        );
        assert_eq!(
            summarize(&s),
            "stopped; 1/2 cameras open; missing: cam1 (no such device); gaitctl start to capture"
        );
        let s = status_with(true, &[("cam0", CameraState::Streaming, None), ("cam1", CameraState::Stalled, None)]);
        assert_eq!(summarize(&s), "capturing 2/2 cameras (recording to /var/lib/gaitrig/recordings/t1.mcap)");
    }

    #[test]
    fn capture_progress_reads_the_counters() {
        let a = Arc::new(CameraStats::default());
        a.progress.store(5, Ordering::Relaxed);
        let cams = vec![("cam0".to_string(), a), ("cam1".to_string(), Arc::new(CameraStats::default()))];
        let p = capture_progress(&cams);
        assert_eq!(p, vec![tp_named(0, "cap-cam0", 5), tp_named(1, "cap-cam1", 0)]);
    }

    fn tp_named(id: u64, name: &str, count: u64) -> ThreadProgress {
        ThreadProgress { id, name: name.into(), count }
    }

    #[test]
    fn stall_hook_parks_while_its_file_exists() {
        let dir = tempfile::tempdir().unwrap();
        let hook = StallHook { file: dir.path().join("cam0") };
        assert!(!hook.park_while_requested());
        std::fs::write(&hook.file, b"").unwrap();
        let file = hook.file.clone();
        let t = std::thread::spawn(move || hook.park_while_requested());
        std::thread::sleep(Duration::from_millis(100));
        assert!(!t.is_finished(), "the hook must hold the thread while the file exists");
        std::fs::remove_file(&file).unwrap();
        assert!(t.join().unwrap());
    }

    #[test]
    fn supervisor_pings_while_progressing_and_stops_when_stalled() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("notify");
        let server = UnixDatagram::bind(&path).unwrap();
        server.set_read_timeout(Some(Duration::from_millis(50))).unwrap();
        let notifier = Arc::new(Notifier::to_address(path.as_os_str()).unwrap());
        let stats = Arc::new(CameraStats::default());
        let cams = vec![("cam0".to_string(), Arc::clone(&stats))];
        let beat = || {
            stats.progress.fetch_add(1, Ordering::Relaxed);
        };
        let clock: SharedClock = Arc::new(SystemClock);
        let sup = spawn_watchdog(notifier, Duration::from_millis(200), move || capture_progress(&cams), clock).unwrap();
        let mut pings = 0;
        for _ in 0..80 {
            beat();
            std::thread::sleep(Duration::from_millis(5));
            pings += recv_all(&server).iter().filter(|m| m.contains("WATCHDOG=1")).count();
        }
        assert!(pings >= 3, "{pings} pings in 400 ms at a 100 ms interval");
        assert!(!recv_all(&server).iter().any(|m| m.contains("STATUS=")), "a stall was reported while beating");
        // Stall: within two intervals the supervisor says so, then stays quiet.
        std::thread::sleep(Duration::from_millis(350));
        let msgs = recv_all(&server);
        assert!(msgs.iter().any(|m| m.contains("STATUS=watchdog: no progress in cap-cam0")), "{msgs:?}");
        std::thread::sleep(Duration::from_millis(300));
        let msgs = recv_all(&server);
        assert!(!msgs.iter().any(|m| m.contains("WATCHDOG=1")), "pinged while stalled: {msgs:?}");
        // Progress again: pings resume.
        for _ in 0..60 {
            beat();
            std::thread::sleep(Duration::from_millis(5));
        }
        assert!(recv_all(&server).iter().any(|m| m.contains("WATCHDOG=1")), "pings did not resume");
        sup.stop();
    }

    proptest! {
        #[test]
        fn ping_iff_every_known_thread_advanced(
            prev in proptest::collection::vec(0u64..1000, 0..8),
            steps in proptest::collection::vec(0u64..3, 0..8),
            extra in 0usize..3,
        ) {
            let previous: Vec<ThreadProgress> = prev.iter().enumerate().map(|(i, c)| tp(i as u64, *c)).collect();
            // Current: the first min(len) threads advanced by `step` (0 = stalled); some
            // previous threads may have gone; `extra` new threads appear.
            let kept = prev.len().min(steps.len());
            let mut current: Vec<ThreadProgress> =
                (0..kept).map(|i| tp(i as u64, prev[i] + steps[i])).collect();
            current.extend((0..extra).map(|j| tp(100 + j as u64, 0)));
            let expect_stalled: Vec<String> =
                (0..kept).filter(|&i| steps[i] == 0).map(|i| format!("cap-cam{i}")).collect();
            let v = judge(&previous, &current);
            if expect_stalled.is_empty() {
                prop_assert_eq!(v, Verdict::Ping);
            } else {
                prop_assert_eq!(v, Verdict::Withhold { stalled: expect_stalled });
            }
        }
    }
}
