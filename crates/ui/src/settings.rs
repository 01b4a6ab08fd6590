//! The screen's settings: `firmware-config/ui.toml`, installed as
//! `/etc/gaitrig/ui.toml`; every key may be left out (its default is in
//! [`Settings::default`]) and the command line overrides the file.
//!
//! Format version 1. Unknown keys are errors, like the rig file's.
//!
//! ```
//! use gaitrig_ui::settings::Settings;
//! let s = Settings::parse("version = 1\npreview_fps = 2.5\n", "ui.toml".as_ref()).unwrap();
//! assert_eq!(s.preview_fps, 2.5);
//! assert_eq!(s.listen.to_string(), "127.0.0.1:8470");
//! let e = Settings::parse("version = 1\npreview_fps = 0\n", "ui.toml".as_ref()).unwrap_err();
//! assert!(e.to_string().contains("preview_fps"), "{e}");
//! ```

use serde::{Deserialize, Serialize};
use std::net::SocketAddr;
use std::path::{Path, PathBuf};

/// The settings format version.
pub const SETTINGS_VERSION: u32 = 1;
/// Where an installed rig keeps them.
pub const DEFAULT_SETTINGS_PATH: &str = "/etc/gaitrig/ui.toml";

/// Errors of the settings file.
#[derive(Debug, thiserror::Error)]
pub enum SettingsError {
    /// Unreadable.
    #[error("cannot read the screen's settings: {source}: {path}")]
    Read {
        /// The OS error.
        source: std::io::Error,
        /// The file.
        path: PathBuf,
    },
    /// Not TOML of the format.
    #[error("{message} in {path}")]
    Syntax {
        /// The parser's message (with the line).
        message: String,
        /// The file.
        path: PathBuf,
    },
    /// A value out of range.
    #[error("{field}: {message} in {path}")]
    Invalid {
        /// The key.
        field: &'static str,
        /// What is wrong.
        message: String,
        /// The file.
        path: PathBuf,
    },
}

/// The settings.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Settings {
    /// [`SETTINGS_VERSION`].
    pub version: u32,
    /// Address and port to listen on. A loopback address keeps the screen
    /// on this PC; any other (e.g. `0.0.0.0:8470`) opens it to the lab
    /// network, where every request needs the token.
    pub listen: SocketAddr,
    /// The token file (readable by group `gaitrig` only).
    pub token_file: PathBuf,
    /// Preview refresh, frames per second per camera.
    pub preview_fps: f64,
    /// gaitd status polls per second.
    pub status_hz: f64,
    /// Host names the screen answers to besides the loopback names (on the
    /// network, any when empty).
    pub allowed_hosts: Vec<String>,
    /// Where recordings started from the screen go (gaitd writes them).
    pub recordings_dir: PathBuf,
    /// The datagram socket overlays arrive on; empty: none.
    pub overlay_socket: PathBuf,
    /// Timeout of a status request to gaitd, seconds.
    pub status_timeout_s: f64,
    /// Timeout of a start or stop request to gaitd, seconds.
    pub action_timeout_s: f64,
}

impl Default for Settings {
    fn default() -> Self {
        Settings {
            version: SETTINGS_VERSION,
            listen: SocketAddr::from(([127, 0, 0, 1], 8470)),
            token_file: PathBuf::from(crate::auth::DEFAULT_TOKEN_PATH),
            preview_fps: 4.0,
            status_hz: 2.0,
            allowed_hosts: Vec::new(),
            recordings_dir: PathBuf::from("/var/lib/gaitrig/recordings"),
            overlay_socket: PathBuf::from(crate::overlay::DEFAULT_OVERLAY_SOCKET),
            status_timeout_s: 2.0,
            action_timeout_s: 40.0,
        }
    }
}

impl Settings {
    /// Parses and checks settings text; `path` names the file in errors.
    pub fn parse(text: &str, path: &Path) -> Result<Settings, SettingsError> {
        let s: Settings =
            toml::from_str(text).map_err(|e| SettingsError::Syntax { message: e.to_string(), path: path.into() })?;
        s.check(path)?;
        Ok(s)
    }

    /// Reads the file; a missing file at the default path gives the defaults.
    pub fn load(path: &Path) -> Result<Settings, SettingsError> {
        match std::fs::read_to_string(path) {
            Ok(t) => Settings::parse(&t, path),
            Err(e) if e.kind() == std::io::ErrorKind::NotFound && path == Path::new(DEFAULT_SETTINGS_PATH) => {
                Ok(Settings::default())
            }
            Err(source) => Err(SettingsError::Read { source, path: path.into() }),
        }
    }

    /// Checks ranges.
    pub fn check(&self, path: &Path) -> Result<(), SettingsError> {
        let bad = |field, message: String| Err(SettingsError::Invalid { field, message, path: path.into() });
        if self.version != SETTINGS_VERSION {
            return bad("version", format!("{} is not supported (this build reads {SETTINGS_VERSION})", self.version));
        }
        if !(self.preview_fps > 0.0 && self.preview_fps <= 30.0) {
            return bad("preview_fps", format!("must be in (0, 30], got {}", self.preview_fps));
        }
        if !(self.status_hz >= 0.2 && self.status_hz <= 10.0) {
            return bad("status_hz", format!("must be in [0.2, 10], got {}", self.status_hz));
        }
        for (field, v) in [("status_timeout_s", self.status_timeout_s), ("action_timeout_s", self.action_timeout_s)] {
            if !(v > 0.0 && v <= 600.0) {
                return bad(field, format!("must be in (0, 600], got {v}"));
            }
        }
        if let Some(h) = self.allowed_hosts.iter().find(|h| h.is_empty() || h.contains('/') || h.len() > 255) {
            return bad("allowed_hosts", format!("{h:?} is not a host name"));
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_shipped_file_is_the_defaults() {
        let p = Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/../../firmware-config/ui.toml"));
        let s = Settings::parse(&std::fs::read_to_string(p).unwrap(), p).unwrap();
        assert_eq!(s, Settings::default());
    }

    #[test]
    fn errors_name_the_key_and_the_file() {
        let e = Settings::parse("version = 1\nlisten = \"nowhere\"\n", Path::new("/etc/gaitrig/ui.toml")).unwrap_err();
        assert!(e.to_string().contains("listen") && e.to_string().ends_with("/etc/gaitrig/ui.toml"), "{e}");
        let e = Settings::parse("version = 1\nlisen = \"127.0.0.1:1\"\n", Path::new("ui.toml")).unwrap_err();
        assert!(e.to_string().contains("lisen"), "{e}");
        let e = Settings::parse("version = 2\n", Path::new("ui.toml")).unwrap_err();
        assert!(e.to_string().contains("version"), "{e}");
        assert!(Settings::load(Path::new("/nonexistent/ui.toml")).is_err());
    }
}
