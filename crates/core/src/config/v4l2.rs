//! `[v4l2]`: where the V4L2 cameras are and how they stream.
//!
//! ```toml
//! [v4l2]
//! dev_root = "/dev"   # where video* and v4l/by-id live; gait-fakecam's mount for emulated cameras
//! buffers = 4         # MMAP buffers per camera, 4..=32
//! ```
//!
//! Camera selectors `/dev/...` are looked up under `dev_root`, so one rig file
//! serves real and emulated cameras.
//!
//! ```
//! let s = gaitrig_core::config::v4l2::V4l2Section::default();
//! assert_eq!(s.dev_root, std::path::PathBuf::from("/dev"));
//! assert_eq!(s.buffers, 4);
//! ```

use super::{ConfigError, Seg, Validator};
use serde::{Deserialize, Serialize};
use std::path::PathBuf;

/// `[v4l2]`.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct V4l2Section {
    /// Where `/dev` is.
    #[serde(default = "default_dev_root")]
    pub dev_root: PathBuf,
    /// MMAP buffers per camera.
    #[serde(default = "default_buffers")]
    pub buffers: u32,
}

fn default_dev_root() -> PathBuf {
    PathBuf::from("/dev")
}

fn default_buffers() -> u32 {
    4
}

impl Default for V4l2Section {
    fn default() -> Self {
        V4l2Section { dev_root: default_dev_root(), buffers: default_buffers() }
    }
}

pub(super) fn validate(v: &Validator<'_>, s: &V4l2Section) -> Result<(), ConfigError> {
    use Seg::Key;
    if !s.dev_root.is_absolute() {
        return Err(v.fail(
            &[Key("v4l2"), Key("dev_root")],
            format!("must be an absolute path, got {:?}", s.dev_root.display().to_string()),
        ));
    }
    if !(4..=32).contains(&s.buffers) {
        return Err(v.fail(&[Key("v4l2"), Key("buffers")], format!("must be between 4 and 32, got {}", s.buffers)));
    }
    Ok(())
}
