//! Signals, the way systemd sends them.
//!
//! - `SIGTERM` (`systemctl stop`) and `SIGINT` (Ctrl-C in a terminal): finish
//!   the recording cleanly, stop capture, exit 0.
//! - `SIGHUP` (`systemctl reload gaitd`, via `ExecReload=`): reload the
//!   configuration, but only while capture is stopped; while it runs the
//!   reload is refused plainly ([`reload_allowed`]), since changing cameras
//!   or modes under a running capture would lose frames.
//!
//! [`spawn`] starts a named thread (`signals`) that waits on a self-pipe
//! (signal-hook) and calls the daemon's handler with a [`SignalEvent`]; the
//! handler runs on that thread, never inside the signal handler, so it may
//! lock, log and talk to the daemon like any other caller.
//!
//! ```
//! use gaitrig_capture::daemon::signals::{event_for, reload_allowed, SignalEvent};
//! assert_eq!(event_for(libc::SIGHUP), Some(SignalEvent::Reload));
//! assert!(matches!(event_for(libc::SIGTERM), Some(SignalEvent::Terminate { .. })));
//! let refused = reload_allowed(true, std::path::Path::new("/etc/gaitrig/rig.toml")).unwrap_err();
//! assert!(refused.to_string().contains("capture is running"));
//! assert!(reload_allowed(false, std::path::Path::new("/etc/gaitrig/rig.toml")).is_ok());
//! ```

use signal_hook::consts::{SIGHUP, SIGINT, SIGTERM};
use signal_hook::iterator::{Handle, Signals};
use std::io;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::thread::JoinHandle;

/// Errors of signal handling.
#[derive(Debug, thiserror::Error)]
pub enum SignalError {
    /// The handlers could not be installed.
    #[error("cannot install handlers for SIGTERM/SIGINT/SIGHUP: {source}")]
    Install {
        /// The OS error.
        source: io::Error,
    },
    /// The listener thread could not be started.
    #[error("cannot start the signal thread: {source}")]
    Spawn {
        /// The OS error.
        source: io::Error,
    },
    /// SIGHUP arrived while capture runs.
    #[error(
        "configuration not reloaded: capture is running; stop it (gaitctl stop) and reload again \
         (systemctl reload gaitd): {path}"
    )]
    ReloadWhileCapturing {
        /// The configuration file that would have been reloaded.
        path: PathBuf,
    },
}

/// What a signal asks the daemon to do.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum SignalEvent {
    /// Finish recording, stop capture and exit 0.
    Terminate {
        /// `SIGTERM` or `SIGINT`.
        signal: &'static str,
        /// How many termination signals came before this one (a second
        /// Ctrl-C is the operator insisting).
        repeat: u32,
    },
    /// Reload the configuration if capture is stopped.
    Reload,
}

/// The event for a signal number, if it is one gaitd handles (`repeat` 0).
pub fn event_for(signal: i32) -> Option<SignalEvent> {
    match signal {
        SIGTERM => Some(SignalEvent::Terminate { signal: "SIGTERM", repeat: 0 }),
        SIGINT => Some(SignalEvent::Terminate { signal: "SIGINT", repeat: 0 }),
        SIGHUP => Some(SignalEvent::Reload),
        _ => None,
    }
}

/// The reload rule: allowed only while capture is stopped.
pub fn reload_allowed(capturing: bool, config: &Path) -> Result<(), SignalError> {
    if capturing { Err(SignalError::ReloadWhileCapturing { path: config.to_path_buf() }) } else { Ok(()) }
}

/// Signal events as flags, for a daemon loop that polls: the handler of
/// [`spawn_flags`] sets them, the loop takes them.
#[derive(Debug, Default)]
pub struct SignalFlags {
    terminate: AtomicBool,
    reload: AtomicBool,
}

impl SignalFlags {
    /// Records an event.
    pub fn record(&self, event: &SignalEvent) {
        match event {
            SignalEvent::Terminate { .. } => self.terminate.store(true, Ordering::SeqCst),
            SignalEvent::Reload => self.reload.store(true, Ordering::SeqCst),
        }
    }

    /// Whether termination was asked for (stays set).
    pub fn terminate_requested(&self) -> bool {
        self.terminate.load(Ordering::SeqCst)
    }

    /// Takes a pending reload request (clears it).
    pub fn take_reload(&self) -> bool {
        self.reload.swap(false, Ordering::SeqCst)
    }
}

/// [`spawn`] with a handler that sets [`SignalFlags`].
pub fn spawn_flags() -> Result<(SignalListener, Arc<SignalFlags>), SignalError> {
    let flags = Arc::new(SignalFlags::default());
    let f = Arc::clone(&flags);
    let listener = spawn(move |e| f.record(&e))?;
    Ok((listener, flags))
}

/// The running signal thread. Dropping it (or [`SignalListener::close`])
/// stops listening and joins the thread.
#[derive(Debug)]
pub struct SignalListener {
    handle: Handle,
    thread: Option<JoinHandle<()>>,
}

impl SignalListener {
    /// Stops listening and waits for the thread (call it from another thread
    /// than the handler's).
    pub fn close(mut self) {
        self.shutdown();
    }

    fn shutdown(&mut self) {
        self.handle.close();
        if let Some(t) = self.thread.take()
            && t.join().is_err()
        {
            tracing::error!("the signal handler thread panicked");
        }
    }
}

impl Drop for SignalListener {
    fn drop(&mut self) {
        self.shutdown();
    }
}

/// Installs handlers for SIGTERM, SIGINT and SIGHUP and calls `handler` on
/// the thread `signals` for each one that arrives.
pub fn spawn<F>(mut handler: F) -> Result<SignalListener, SignalError>
where
    F: FnMut(SignalEvent) + Send + 'static,
{
    let mut signals = Signals::new([SIGTERM, SIGINT, SIGHUP]).map_err(|source| SignalError::Install { source })?;
    let handle = signals.handle();
    let thread = std::thread::Builder::new()
        .name("signals".into())
        .spawn(move || {
            let mut terminations = 0u32;
            for sig in signals.forever() {
                match event_for(sig) {
                    Some(SignalEvent::Terminate { signal, .. }) => {
                        tracing::info!(signal, "termination requested");
                        handler(SignalEvent::Terminate { signal, repeat: terminations });
                        terminations = terminations.saturating_add(1);
                    }
                    Some(SignalEvent::Reload) => {
                        tracing::info!(signal = "SIGHUP", "reload requested");
                        handler(SignalEvent::Reload);
                    }
                    None => {}
                }
            }
        })
        .map_err(|source| SignalError::Spawn { source })?;
    Ok(SignalListener { handle, thread: Some(thread) })
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::time::Duration;

    #[test]
    fn signals_reach_the_handler_in_order() {
        let (tx, rx) = crossbeam_channel::unbounded();
        let listener = spawn(move |e| {
            let _ = tx.send(e);
        })
        .unwrap();
        for sig in
            [nix::sys::signal::Signal::SIGHUP, nix::sys::signal::Signal::SIGTERM, nix::sys::signal::Signal::SIGTERM]
        {
            nix::sys::signal::raise(sig).unwrap();
            // Signals of one kind coalesce while pending: let each be taken.
            std::thread::sleep(Duration::from_millis(30));
        }
        let got: Vec<SignalEvent> = (0..3).map(|_| rx.recv_timeout(Duration::from_secs(2)).unwrap()).collect();
        assert_eq!(
            got,
            vec![
                SignalEvent::Reload,
                SignalEvent::Terminate { signal: "SIGTERM", repeat: 0 },
                SignalEvent::Terminate { signal: "SIGTERM", repeat: 1 },
            ]
        );
        listener.close();
    }

    #[test]
    fn flags_keep_terminate_and_take_reload() {
        let f = SignalFlags::default();
        assert!(!f.terminate_requested() && !f.take_reload());
        f.record(&SignalEvent::Reload);
        assert!(f.take_reload());
        assert!(!f.take_reload());
        f.record(&SignalEvent::Terminate { signal: "SIGTERM", repeat: 0 });
        assert!(f.terminate_requested() && f.terminate_requested());
    }

    #[test]
    fn refusal_names_the_file_last() {
        let e = reload_allowed(true, Path::new("/etc/gaitrig/rig.toml")).unwrap_err();
        let msg = e.to_string();
        assert!(msg.contains("gaitctl stop"), "{msg}");
        assert!(msg.ends_with("/etc/gaitrig/rig.toml"), "{msg}");
        assert_eq!(event_for(libc::SIGUSR1), None);
    }
}
