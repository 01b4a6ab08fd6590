//! The calibration file (`firmware-config/calibration.toml`, or
//! `/etc/gaitrig/calibration.toml` on an installed rig) and its exports.
//!
//! Format version 1 (TOML):
//!
//! ```toml
//! version = 1
//! created = "2026-12-13T20:30:00Z"   # UTC, when the file was written
//! board = "chessboard:9x6:0.025"     # the board of the latest calibration
//!
//! [[camera]]
//! id = "cam0"
//! image_width = 1920                 # the camera mode the calibration is for
//! image_height = 1080
//! model = "opencv-brown5"            # OpenCV pinhole K with (k1 k2 p1 p2 k3)
//! fx = 1185.6
//! fy = 1185.6
//! cx = 959.5
//! cy = 539.5
//! k1 = -0.12
//! k2 = 0.03
//! p1 = 0.0005
//! p2 = -0.0003
//! k3 = 0.0
//! rms_px = 0.08                      # reprojection RMS of the intrinsic calibration
//! views = 24
//! date = "2026-12-13T20:30:00Z"
//! # optional, from `gaitctl calibrate extrinsics`:
//! extrinsics = { rvec = [0.1, 0.2, 0.3], tvec = [0.0, 0.0, 2.5], rms_px = 0.1, date = "..." }
//! ```
//!
//! `rvec` (Rodrigues) and `tvec` are world-to-camera (OpenCV's convention,
//! `X_cam = R X_world + t`), metres, world frame: floor z = 0, z up, x along
//! the walking direction. Invariants (checked by [`parse`]): version 1,
//! unique ids, positive sizes and focal lengths, finite numbers.
//!
//! ```
//! use gaitrig_core::calibration::{parse, Calibration};
//! let text = r#"
//! version = 1
//! created = "2026-12-13T20:30:00Z"
//! [[camera]]
//! id = "cam0"
//! image_width = 640
//! image_height = 480
//! model = "opencv-brown5"
//! fx = 500.0
//! fy = 500.0
//! cx = 319.5
//! cy = 239.5
//! k1 = -0.1
//! k2 = 0.0
//! p1 = 0.0
//! p2 = 0.0
//! k3 = 0.0
//! "#;
//! let cal: Calibration = parse(text, std::path::Path::new("calibration.toml")).unwrap();
//! assert_eq!(cal.camera("cam0").unwrap().intrinsics().width, 640);
//! ```

use std::path::{Path, PathBuf};

use nalgebra::{Rotation3, Vector3};
use serde::{Deserialize, Serialize};

use crate::camera::{CameraPose, Distortion, Intrinsics};
use crate::config::RigConfig;

/// The format version this build writes and reads.
pub const CALIBRATION_VERSION: u32 = 1;
/// The model name of OpenCV's 5-coefficient pinhole.
pub const MODEL_BROWN5: &str = "opencv-brown5";
/// Default location in the source tree.
pub const DEFAULT_PATH: &str = "firmware-config/calibration.toml";
/// Location on an installed rig.
pub const INSTALLED_PATH: &str = "/etc/gaitrig/calibration.toml";

/// Errors of the calibration file.
#[derive(Debug, thiserror::Error)]
pub enum StoreError {
    /// I/O.
    #[error("cannot {action} calibration: {source}: {}", path.display())]
    Io {
        /// Read or write.
        action: &'static str,
        /// The error.
        source: std::io::Error,
        /// The file.
        path: PathBuf,
    },
    /// Not TOML of this format.
    #[error("calibration does not parse: {}: {}", error.message().trim(), path.display())]
    Parse {
        /// What toml says (its multi-line rendering with the snippet is `error.to_string()`).
        error: toml::de::Error,
        /// The file.
        path: PathBuf,
    },
    /// The calibration cannot be written as TOML.
    #[error("calibration cannot be written as TOML: {source}: {}", path.display())]
    Encode {
        /// What toml says.
        source: toml::ser::Error,
        /// The file.
        path: PathBuf,
    },
    /// A field with a bad value.
    #[error("calibration camera {camera:?} field {field}: {reason}: {}", path.display())]
    Invalid {
        /// Camera id (empty for top-level fields).
        camera: String,
        /// Field.
        field: &'static str,
        /// Why.
        reason: String,
        /// The file.
        path: PathBuf,
    },
    /// Size does not match the camera mode.
    #[error(
        "calibration of camera {camera} is for {}x{} but the camera mode is {}x{}; recalibrate at the mode's size: {}",
        calibrated.0, calibrated.1, mode.0, mode.1, path.display()
    )]
    SizeMismatch {
        /// Camera.
        camera: String,
        /// Calibrated size.
        calibrated: (u32, u32),
        /// Configured mode.
        mode: (u32, u32),
        /// The calibration file.
        path: PathBuf,
    },
}

/// A camera's pose from the extrinsic calibration.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Extrinsics {
    /// World-to-camera rotation, Rodrigues vector.
    pub rvec: [f64; 3],
    /// World-to-camera translation, m.
    pub tvec: [f64; 3],
    /// Reprojection RMS, px.
    #[serde(default)]
    pub rms_px: f64,
    /// When it was calibrated (UTC).
    #[serde(default)]
    pub date: String,
}

impl Extrinsics {
    /// From a pose.
    pub fn from_pose(pose: &CameraPose, rms_px: f64, date: &str) -> Extrinsics {
        let r = pose.rotation.scaled_axis();
        let t = pose.translation;
        Extrinsics { rvec: [r.x, r.y, r.z], tvec: [t.x, t.y, t.z], rms_px, date: date.to_string() }
    }

    /// As a pose.
    pub fn pose(&self) -> CameraPose {
        CameraPose {
            rotation: Rotation3::from_scaled_axis(Vector3::from(self.rvec)),
            translation: Vector3::from(self.tvec),
        }
    }
}

/// One camera's calibration.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CameraCalibration {
    /// Camera id from the rig configuration.
    pub id: String,
    /// Image width the calibration is for, px.
    pub image_width: u32,
    /// Image height, px.
    pub image_height: u32,
    /// Lens model, [`MODEL_BROWN5`].
    pub model: String,
    /// Focal length x, px.
    pub fx: f64,
    /// Focal length y, px.
    pub fy: f64,
    /// Principal point x, px.
    pub cx: f64,
    /// Principal point y, px.
    pub cy: f64,
    /// Radial r^2.
    pub k1: f64,
    /// Radial r^4.
    pub k2: f64,
    /// Tangential p1.
    pub p1: f64,
    /// Tangential p2.
    pub p2: f64,
    /// Radial r^6.
    pub k3: f64,
    /// Intrinsic reprojection RMS, px.
    #[serde(default)]
    pub rms_px: f64,
    /// Views used.
    #[serde(default)]
    pub views: u32,
    /// When calibrated (UTC).
    #[serde(default)]
    pub date: String,
    /// Pose, once extrinsics are calibrated.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub extrinsics: Option<Extrinsics>,
}

impl CameraCalibration {
    /// From intrinsics and distortion.
    pub fn new(id: &str, k: &Intrinsics, d: &Distortion, rms_px: f64, views: u32, date: &str) -> CameraCalibration {
        CameraCalibration {
            id: id.to_string(),
            image_width: k.width,
            image_height: k.height,
            model: MODEL_BROWN5.to_string(),
            fx: k.fx,
            fy: k.fy,
            cx: k.cx,
            cy: k.cy,
            k1: d.k1,
            k2: d.k2,
            p1: d.p1,
            p2: d.p2,
            k3: d.k3,
            rms_px,
            views,
            date: date.to_string(),
            extrinsics: None,
        }
    }

    /// The intrinsics.
    pub fn intrinsics(&self) -> Intrinsics {
        Intrinsics {
            width: self.image_width,
            height: self.image_height,
            fx: self.fx,
            fy: self.fy,
            cx: self.cx,
            cy: self.cy,
        }
    }

    /// The distortion.
    pub fn distortion(&self) -> Distortion {
        Distortion { k1: self.k1, k2: self.k2, p1: self.p1, p2: self.p2, k3: self.k3 }
    }
}

/// The calibration file.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Calibration {
    /// [`CALIBRATION_VERSION`].
    pub version: u32,
    /// When written (UTC).
    #[serde(default)]
    pub created: String,
    /// Board of the latest calibration.
    #[serde(default)]
    pub board: String,
    /// Cameras.
    #[serde(default, rename = "camera")]
    pub cameras: Vec<CameraCalibration>,
}

impl Default for Calibration {
    fn default() -> Self {
        Calibration { version: CALIBRATION_VERSION, created: String::new(), board: String::new(), cameras: Vec::new() }
    }
}

impl Calibration {
    /// A camera's entry.
    pub fn camera(&self, id: &str) -> Option<&CameraCalibration> {
        self.cameras.iter().find(|c| c.id == id)
    }

    /// Inserts or replaces a camera's intrinsics, keeping its extrinsics
    /// only if the image size is unchanged.
    pub fn upsert(&mut self, mut cam: CameraCalibration) {
        if let Some(old) = self.cameras.iter_mut().find(|c| c.id == cam.id) {
            if cam.extrinsics.is_none() && (old.image_width, old.image_height) == (cam.image_width, cam.image_height) {
                cam.extrinsics = old.extrinsics.take();
            }
            *old = cam;
        } else {
            self.cameras.push(cam);
        }
    }
}

/// Parses and validates calibration text; `path` is for messages.
pub fn parse(text: &str, path: &Path) -> Result<Calibration, StoreError> {
    let cal: Calibration =
        toml::from_str(text).map_err(|error| StoreError::Parse { error, path: path.to_path_buf() })?;
    let invalid = |camera: &str, field: &'static str, reason: String| StoreError::Invalid {
        camera: camera.to_string(),
        field,
        reason,
        path: path.to_path_buf(),
    };
    if cal.version != CALIBRATION_VERSION {
        return Err(invalid(
            "",
            "version",
            format!("version {} is not supported (this build reads {CALIBRATION_VERSION})", cal.version),
        ));
    }
    let mut seen = std::collections::BTreeSet::new();
    for c in &cal.cameras {
        if !seen.insert(c.id.clone()) {
            return Err(invalid(&c.id, "id", "appears twice".into()));
        }
        if c.model != MODEL_BROWN5 {
            return Err(invalid(&c.id, "model", format!("{:?} is not supported (only {MODEL_BROWN5:?})", c.model)));
        }
        if c.image_width == 0 || c.image_height == 0 {
            return Err(invalid(&c.id, "image_width", "image size must be positive".into()));
        }
        for (field, v) in [("fx", c.fx), ("fy", c.fy)] {
            if !(v.is_finite() && v > 0.0) {
                return Err(invalid(&c.id, field, format!("{v} is not a positive focal length")));
            }
        }
        for (field, v) in
            [("cx", c.cx), ("cy", c.cy), ("k1", c.k1), ("k2", c.k2), ("p1", c.p1), ("p2", c.p2), ("k3", c.k3)]
        {
            if !v.is_finite() {
                return Err(invalid(&c.id, field, format!("{v} is not finite")));
            }
        }
        if let Some(e) = &c.extrinsics
            && e.rvec.iter().chain(&e.tvec).any(|v| !v.is_finite())
        {
            return Err(invalid(&c.id, "extrinsics", "rvec/tvec must be finite".into()));
        }
    }
    Ok(cal)
}

/// Loads a calibration file.
pub fn load(path: &Path) -> Result<Calibration, StoreError> {
    let text = std::fs::read_to_string(path).map_err(|source| StoreError::Io {
        action: "read",
        source,
        path: path.to_path_buf(),
    })?;
    parse(&text, path)
}

/// Writes a calibration file atomically (temporary file + rename).
pub fn save(cal: &Calibration, path: &Path) -> Result<(), StoreError> {
    let body = toml::to_string(cal).map_err(|source| StoreError::Encode { source, path: path.to_path_buf() })?;
    let text = format!(
        "# gaitrig camera calibration, format version {CALIBRATION_VERSION}; written by `gaitctl calibrate`.\n\
         # Model: OpenCV pinhole K with distortion (k1 k2 p1 p2 k3); extrinsics rvec/tvec world-to-camera, metres,\n\
         # world frame: floor z = 0, z up, x along the walking direction.\n{body}"
    );
    let tmp = path.with_extension("toml.tmp");
    let io = |source| StoreError::Io { action: "write", source, path: path.to_path_buf() };
    if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).map_err(io)?;
    }
    std::fs::write(&tmp, text).map_err(io)?;
    std::fs::rename(&tmp, path).map_err(io)
}

/// What [`check_against`] found.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct CheckReport {
    /// Rig cameras with a matching calibration.
    pub calibrated: Vec<String>,
    /// Rig cameras without one (not undistorted).
    pub uncalibrated: Vec<String>,
    /// Calibrated cameras the rig does not have.
    pub unknown: Vec<String>,
}

/// Checks a calibration against the rig: every calibrated rig camera's image
/// size must equal its mode. `path` names the calibration in errors.
pub fn check_against(cal: &Calibration, rig: &RigConfig, path: &Path) -> Result<CheckReport, StoreError> {
    let mut r = CheckReport::default();
    for cam in &rig.cameras {
        match cal.camera(&cam.id) {
            Some(c) => {
                if (c.image_width, c.image_height) != (cam.mode.width, cam.mode.height) {
                    return Err(StoreError::SizeMismatch {
                        camera: cam.id.clone(),
                        calibrated: (c.image_width, c.image_height),
                        mode: (cam.mode.width, cam.mode.height),
                        path: path.to_path_buf(),
                    });
                }
                r.calibrated.push(cam.id.clone());
            }
            None => r.uncalibrated.push(cam.id.clone()),
        }
    }
    for c in &cal.cameras {
        if !rig.cameras.iter().any(|k| k.id == c.id) {
            r.unknown.push(c.id.clone());
        }
    }
    Ok(r)
}

/// UTC date-time (RFC 3339, seconds) of a CLOCK_REALTIME instant in ns.
pub fn utc_string(realtime_ns: i64) -> String {
    let secs = realtime_ns.div_euclid(1_000_000_000);
    let days = secs.div_euclid(86_400);
    let rem = secs.rem_euclid(86_400);
    // Howard Hinnant's civil-from-days.
    let z = days + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z - era * 146_097;
    let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let d = doy - (153 * mp + 2) / 5 + 1;
    let m = if mp < 10 { mp + 3 } else { mp - 9 };
    let y = yoe + era * 400 + i64::from(m <= 2);
    format!("{y:04}-{m:02}-{d:02}T{:02}:{:02}:{:02}Z", rem / 3600, rem % 3600 / 60, rem % 60)
}

/// A camera id as an identifier (OpenCV FileStorage keys, Pose2Sim tables):
/// characters other than ASCII letters, digits and `_` become `_`.
pub fn cv_key(id: &str) -> String {
    let mut k: String = id.chars().map(|c| if c.is_ascii_alphanumeric() || c == '_' { c } else { '_' }).collect();
    if !k.starts_with(|c: char| c.is_ascii_alphabetic()) {
        k.insert_str(0, "cam_");
    }
    k
}

/// Exports to a Pose2Sim-style `Calib.toml`: one table per camera with
/// `name`, `size`, `matrix`, `distortions` (k1 k2 p1 p2; Pose2Sim has no k3),
/// `rotation` (Rodrigues) and `translation` (m, world to camera; zeros until
/// extrinsics exist), `fisheye = false`, and a `[metadata]` table.
pub fn export_pose2sim(cal: &Calibration, path: &Path) -> Result<(), StoreError> {
    let f = |v: f64| format!("{v:?}");
    let mut out = String::new();
    for c in &cal.cameras {
        let e = c.extrinsics.clone().unwrap_or(Extrinsics {
            rvec: [0.0; 3],
            tvec: [0.0; 3],
            rms_px: 0.0,
            date: String::new(),
        });
        out.push_str(&format!("[{}]\n", cv_key(&c.id)));
        out.push_str(&format!("name = \"{}\"\n", c.id.replace('"', "")));
        out.push_str(&format!("size = [ {}, {}]\n", f(c.image_width as f64), f(c.image_height as f64)));
        out.push_str(&format!(
            "matrix = [ [ {}, 0.0, {}], [ 0.0, {}, {}], [ 0.0, 0.0, 1.0]]\n",
            f(c.fx),
            f(c.cx),
            f(c.fy),
            f(c.cy)
        ));
        out.push_str(&format!("distortions = [ {}, {}, {}, {}]\n", f(c.k1), f(c.k2), f(c.p1), f(c.p2)));
        out.push_str(&format!("rotation = [ {}, {}, {}]\n", f(e.rvec[0]), f(e.rvec[1]), f(e.rvec[2])));
        out.push_str(&format!("translation = [ {}, {}, {}]\n", f(e.tvec[0]), f(e.tvec[1]), f(e.tvec[2])));
        out.push_str("fisheye = false\n\n");
    }
    let err = cal.cameras.iter().filter_map(|c| c.extrinsics.as_ref().map(|e| e.rms_px)).fold(0.0, f64::max);
    out.push_str(&format!("[metadata]\nadjusted = false\nerror = {}\n", f(err)));
    std::fs::write(path, out).map_err(|source| StoreError::Io { action: "write", source, path: path.to_path_buf() })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn utc_strings() {
        assert_eq!(utc_string(0), "1970-01-01T00:00:00Z");
        assert_eq!(utc_string(1_796_000_000 * 1_000_000_000), "2026-11-30T00:53:20Z");
    }

    #[test]
    fn round_trip_and_validation() {
        let mut cal = Calibration::default();
        let k = Intrinsics::from_hfov(640, 480, 70.0);
        let mut c = CameraCalibration::new("cam0", &k, &Distortion { k1: -0.1, ..Default::default() }, 0.1, 20, "d");
        c.extrinsics = Some(Extrinsics::from_pose(&CameraPose::on_rig(30.0, 1.0, 2.5, 1.0), 0.2, "d"));
        cal.upsert(c);
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("c.toml");
        save(&cal, &p).unwrap();
        let back = load(&p).unwrap();
        assert_eq!(back.cameras.len(), 1);
        let (a, b) =
            (cal.cameras[0].extrinsics.as_ref().unwrap().pose(), back.cameras[0].extrinsics.as_ref().unwrap().pose());
        assert!((a.center() - b.center()).norm() < 1e-9);
        let bad = std::fs::read_to_string(&p).unwrap().replace("fx = ", "fx = -");
        let e = parse(&bad, &p).unwrap_err().to_string();
        assert!(e.contains("fx") && e.contains("cam0") && e.ends_with("c.toml"), "{e}");
    }
}
