//! Camera selectors: how the configuration names a camera so that it is found
//! again after an unplug, whatever `/dev/videoN` it gets.
//!
//! - `/dev/v4l/by-id/...`: udev's link by USB vendor, model and serial (stable
//!   across ports and reboots; needs distinct serials).
//! - `/dev/v4l/by-path/...`: udev's link by USB port (stable while the cable
//!   stays in its port).
//! - `serial:<S>`: the by-id link whose name carries serial `S`.
//!
//! A *dev root* other than `/dev` (an emulator's mount) replaces the `/dev`
//! prefix, so one rig file serves real and emulated cameras.
//!
//! ```
//! use gaitrig_core::config::selector::{remap, serial_of_by_id};
//! use std::path::Path;
//! assert_eq!(remap("/dev/v4l/by-id/x", Path::new("/tmp/fc")), Path::new("/tmp/fc/v4l/by-id/x"));
//! assert_eq!(serial_of_by_id("usb-Razer_Inc_Razer_Kiyo_Pro_KP0001A1-video-index0"), Some("KP0001A1"));
//! ```

use std::path::{Path, PathBuf};

/// Why a selector did not lead to a device.
#[derive(Debug, thiserror::Error, PartialEq, Eq)]
pub enum SelectorError {
    /// Nothing at the path (unplugged, or a typo).
    #[error("no device at selector {selector:?} (unplugged? `gaitctl cameras` lists what is present): {path}")]
    Missing {
        /// The selector.
        selector: String,
        /// Where we looked.
        path: PathBuf,
    },
    /// No by-id link carries the serial.
    #[error("no camera with USB serial {serial:?} (by-id links present: {present}): {dir}")]
    NoSerial {
        /// The serial.
        serial: String,
        /// What is there.
        present: String,
        /// The by-id directory.
        dir: PathBuf,
    },
    /// Several links carry the serial.
    #[error("USB serial {serial:?} matches several cameras ({matches}); use a by-path selector: {dir}")]
    Ambiguous {
        /// The serial.
        serial: String,
        /// The matches.
        matches: String,
        /// The by-id directory.
        dir: PathBuf,
    },
}

/// Puts a `/dev/...` path under `dev_root`.
pub fn remap(path: &str, dev_root: &Path) -> PathBuf {
    match path.strip_prefix("/dev/") {
        Some(rest) if dev_root != Path::new("/dev") => dev_root.join(rest),
        _ => PathBuf::from(path),
    }
}

/// The serial in a udev by-id name `usb-<vendor>_<model>_<serial>-video-index<N>`.
pub fn serial_of_by_id(name: &str) -> Option<&str> {
    let stem = &name[..name.rfind("-video-index")?];
    let s = &stem[stem.rfind('_')? + 1..];
    (!s.is_empty()).then_some(s)
}

/// Resolves a selector to the device path it currently names (symlinks
/// followed, so the result is the `videoN` node).
pub fn resolve(selector: &str, dev_root: &Path) -> Result<PathBuf, SelectorError> {
    let link = if let Some(serial) = selector.strip_prefix("serial:") {
        let dir = dev_root.join("v4l/by-id");
        let names: Vec<String> = std::fs::read_dir(&dir)
            .map(|rd| rd.filter_map(|e| e.ok()).map(|e| e.file_name().to_string_lossy().into_owned()).collect())
            .unwrap_or_default();
        let mut matches: Vec<&String> =
            names.iter().filter(|n| serial_of_by_id(n) == Some(serial) && n.ends_with("-video-index0")).collect();
        matches.sort();
        match matches.as_slice() {
            [one] => dir.join(one),
            [] => {
                return Err(SelectorError::NoSerial {
                    serial: serial.to_string(),
                    present: if names.is_empty() { "none".into() } else { names.join(", ") },
                    dir,
                });
            }
            many => {
                return Err(SelectorError::Ambiguous {
                    serial: serial.to_string(),
                    matches: many.iter().map(|s| s.as_str()).collect::<Vec<_>>().join(", "),
                    dir,
                });
            }
        }
    } else {
        remap(selector, dev_root)
    };
    std::fs::canonicalize(&link).map_err(|_| SelectorError::Missing { selector: selector.to_string(), path: link })
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    #[test]
    fn resolves_links_and_serials() {
        let d = tempfile::tempdir().unwrap();
        let root = d.path();
        std::fs::create_dir_all(root.join("v4l/by-id")).unwrap();
        std::fs::write(root.join("video3"), b"").unwrap();
        std::os::unix::fs::symlink("../../video3", root.join("v4l/by-id/usb-A_B_SER1-video-index0")).unwrap();
        let want = std::fs::canonicalize(root.join("video3")).unwrap();
        assert_eq!(resolve("/dev/v4l/by-id/usb-A_B_SER1-video-index0", root).unwrap(), want);
        assert_eq!(resolve("serial:SER1", root).unwrap(), want);
        let e = resolve("serial:NOPE", root).unwrap_err().to_string();
        assert!(e.contains("usb-A_B_SER1-video-index0"), "{e}");
        assert!(matches!(resolve("/dev/v4l/by-id/gone", root), Err(SelectorError::Missing { .. })));
    }

    #[test]
    fn by_id_serials() {
        assert_eq!(serial_of_by_id("usb-046d_HD_Pro_Webcam_C920_ABCD1234-video-index1"), Some("ABCD1234"));
        assert_eq!(serial_of_by_id("garbage"), None);
    }
}
