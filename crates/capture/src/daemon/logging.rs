//! Log output: journald with structured fields under systemd, plain text
//! otherwise.
//!
//! systemd connects a service's stderr to the journal and sets
//! `JOURNAL_STREAM=<device>:<inode>` to that stream. When stderr still is that
//! stream ([`choose_backend`]), [`init`] logs natively to journald: every
//! event and span field becomes a journal field (`camera` -> `CAMERA=cam3`,
//! `sequence` -> `SEQUENCE=1234`), so `journalctl -u gaitd CAMERA=cam3` shows
//! one camera. Otherwise (a terminal, a test, a pipe) it writes text to
//! stderr. `GAITRIG_LOG` (or `RUST_LOG`) sets the filter (default `info`).
//!
//! ```
//! use gaitrig_capture::daemon::logging::{choose_backend, LogBackend};
//! assert_eq!(choose_backend(Some("8:12345"), Some((8, 12345))), LogBackend::Journald);
//! assert_eq!(choose_backend(Some("8:12345"), Some((8, 999))), LogBackend::Text);
//! assert_eq!(choose_backend(None, Some((8, 12345))), LogBackend::Text);
//! ```

use std::os::fd::AsFd;
use tracing_subscriber::EnvFilter;
use tracing_subscriber::layer::SubscriberExt;
use tracing_subscriber::util::SubscriberInitExt;

/// Where logs go.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum LogBackend {
    /// Native journald protocol, structured fields.
    Journald,
    /// Human-readable text on stderr.
    Text,
}

/// Journald when `JOURNAL_STREAM` (`"dev:inode"`) names the stream stderr is
/// connected to, text otherwise (including a malformed variable).
pub fn choose_backend(journal_stream: Option<&str>, stderr_dev_ino: Option<(u64, u64)>) -> LogBackend {
    let parsed = journal_stream.and_then(|s| {
        let (dev, ino) = s.trim().split_once(':')?;
        Some((dev.parse::<u64>().ok()?, ino.parse::<u64>().ok()?))
    });
    match (parsed, stderr_dev_ino) {
        (Some(a), Some(b)) if a == b => LogBackend::Journald,
        _ => LogBackend::Text,
    }
}

fn stderr_dev_ino() -> Option<(u64, u64)> {
    let st = nix::sys::stat::fstat(std::io::stderr().as_fd()).ok()?;
    Some((st.st_dev, st.st_ino))
}

/// The filter: `GAITRIG_LOG`, else `RUST_LOG`, else `info`.
fn filter() -> EnvFilter {
    EnvFilter::try_from_env("GAITRIG_LOG")
        .or_else(|_| EnvFilter::try_from_default_env())
        .unwrap_or_else(|_| EnvFilter::new("info"))
}

/// Installs the global subscriber for a gaitrig binary and says which
/// backend it chose. Falls back to text (with a warning) when journald is
/// wanted but its socket cannot be reached. Calling it twice keeps the first.
pub fn init() -> LogBackend {
    let journal_stream = std::env::var("JOURNAL_STREAM").ok();
    let wanted = choose_backend(journal_stream.as_deref(), stderr_dev_ino());
    if wanted == LogBackend::Journald {
        match tracing_journald::layer() {
            Ok(layer) => {
                let layer = layer.with_field_prefix(None);
                if tracing_subscriber::registry().with(filter()).with(layer).try_init().is_ok() {
                    return LogBackend::Journald;
                }
                return LogBackend::Text;
            }
            Err(e) => {
                let _ = tracing_subscriber::registry()
                    .with(filter())
                    .with(tracing_subscriber::fmt::layer().with_writer(std::io::stderr))
                    .try_init();
                tracing::warn!("journald is not reachable ({e}); logging text to stderr");
                return LogBackend::Text;
            }
        }
    }
    let _ = tracing_subscriber::registry()
        .with(filter())
        .with(tracing_subscriber::fmt::layer().with_writer(std::io::stderr))
        .try_init();
    LogBackend::Text
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn malformed_journal_stream_means_text() {
        for bad in ["", "8", "8:", ":5", "x:y", "8:5:1"] {
            assert_eq!(choose_backend(Some(bad), Some((8, 5))), LogBackend::Text, "{bad:?}");
        }
        assert_eq!(choose_backend(Some(" 8:5\n"), Some((8, 5))), LogBackend::Journald);
        assert_eq!(choose_backend(Some("8:5"), None), LogBackend::Text);
    }

    #[test]
    fn stderr_is_inspectable() {
        // The test harness has some stderr; its identity must be readable so
        // the comparison with JOURNAL_STREAM can be made at all.
        assert!(stderr_dev_ino().is_some());
    }
}
