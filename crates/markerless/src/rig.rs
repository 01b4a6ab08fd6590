//! The calibrated rig as the triangulation sees it: per camera its lens and
//! its pose in the calibration's world frame, or why it cannot take part.
//!
//! A rig comes from our `calibration.toml` ([`Rig::from_calibration`]) or
//! from a Pose2Sim `Calib.toml` ([`read_pose2sim`], the layout
//! [`gaitrig_core::calibration::export_pose2sim`] writes: one table per
//! camera with `name`, `size`, `matrix`, `distortions` (k1 k2 p1 p2),
//! `rotation` (Rodrigues, world to camera), `translation`, `fisheye`).
//! A Pose2Sim camera whose rotation and translation are both zero has no
//! extrinsics (our export writes zeros until they are calibrated).
//!
//! Cameras keep the order the caller asks for (the recording's or the
//! videos'), so view `c` of a frame is camera `c` of the rig.
//!
//! ```
//! use gaitrig_core::calibration::{Calibration, CameraCalibration, Extrinsics};
//! use gaitrig_core::camera::{CameraPose, Distortion, Intrinsics};
//! use gaitrig_markerless::rig::{CameraState, Rig};
//! let k = Intrinsics::from_hfov(1920, 1080, 78.0);
//! let mut cal = Calibration::default();
//! let mut a = CameraCalibration::new("a", &k, &Distortion::default(), 0.1, 10, "");
//! a.extrinsics = Some(Extrinsics::from_pose(&CameraPose::on_rig(0.0, 1.0, 2.5, 0.9), 0.1, ""));
//! cal.upsert(a);
//! cal.upsert(CameraCalibration::new("b", &k, &Distortion::default(), 0.1, 10, ""));
//! let rig = Rig::from_calibration(&cal, &["a", "b", "c"]);
//! assert!(matches!(rig.cameras[0].state, CameraState::Ready(_)));
//! assert_eq!(rig.cameras[1].state, CameraState::NoExtrinsics);
//! assert_eq!(rig.cameras[2].state, CameraState::NoCalibration);
//! assert_eq!(rig.ready(), 1);
//! ```

use std::path::{Path, PathBuf};

use nalgebra::{Matrix3, Point3, Vector3};

use gaitrig_core::calibration::{Calibration, CameraCalibration, Extrinsics, MODEL_BROWN5};
use gaitrig_core::camera::CameraModel;

/// Why a Pose2Sim calibration cannot be read.
#[derive(Debug, thiserror::Error)]
pub enum RigError {
    /// The file cannot be read.
    #[error("cannot read calibration: {source}: {}", path.display())]
    Io {
        /// Why.
        source: std::io::Error,
        /// The file.
        path: PathBuf,
    },
    /// Not TOML.
    #[error("calibration is not TOML: {source}: {}", path.display())]
    Toml {
        /// The parser's error.
        source: toml::de::Error,
        /// The file.
        path: PathBuf,
    },
    /// A camera table lacks a field or has a bad value.
    #[error("calibration camera {camera:?} field {field}: {reason}: {}", path.display())]
    Field {
        /// The camera table.
        camera: String,
        /// The field.
        field: &'static str,
        /// What is wrong.
        reason: &'static str,
        /// The file.
        path: PathBuf,
    },
    /// Our calibration format, invalid.
    #[error(transparent)]
    Ours(gaitrig_core::calibration::StoreError),
    /// No camera in the file.
    #[error("calibration has no camera tables: {}", path.display())]
    Empty {
        /// The file.
        path: PathBuf,
    },
}

/// Whether a camera can take part in the triangulation.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum CameraState {
    /// Calibrated inside and out.
    Ready(CameraModel),
    /// The calibration has no entry for the camera.
    NoCalibration,
    /// Intrinsics only: its pose in the world is unknown.
    NoExtrinsics,
    /// The calibration is for another image size than the camera's images.
    SizeMismatch {
        /// Calibrated size.
        calibrated: (u32, u32),
        /// The images' size.
        images: (u32, u32),
    },
}

/// One camera of the rig.
#[derive(Debug, Clone, PartialEq)]
pub struct RigCamera {
    /// Camera id.
    pub id: String,
    /// Its model, or why it has none.
    pub state: CameraState,
}

impl RigCamera {
    /// The model, when the camera is ready.
    pub fn model(&self) -> Option<&CameraModel> {
        match &self.state {
            CameraState::Ready(m) => Some(m),
            _ => None,
        }
    }
}

/// The cameras, in the order the frames' views come in.
#[derive(Debug, Clone, PartialEq)]
pub struct Rig {
    /// One per view.
    pub cameras: Vec<RigCamera>,
}

fn model_of(c: &CameraCalibration, e: &Extrinsics) -> CameraModel {
    CameraModel { intrinsics: c.intrinsics(), distortion: c.distortion(), pose: e.pose() }
}

impl Rig {
    /// The cameras `order` from a calibration: ready when it has intrinsics
    /// and extrinsics.
    pub fn from_calibration<S: AsRef<str>>(cal: &Calibration, order: &[S]) -> Rig {
        let cameras = order
            .iter()
            .map(|id| {
                let id = id.as_ref();
                let state = match cal.camera(id) {
                    None => CameraState::NoCalibration,
                    Some(c) => match &c.extrinsics {
                        None => CameraState::NoExtrinsics,
                        Some(e) => CameraState::Ready(model_of(c, e)),
                    },
                };
                RigCamera { id: id.to_string(), state }
            })
            .collect();
        Rig { cameras }
    }

    /// Number of cameras ready to triangulate.
    pub fn ready(&self) -> usize {
        self.cameras.iter().filter(|c| c.model().is_some()).count()
    }

    /// Marks camera `c` unusable because its images are `images` (w, h) but
    /// its calibration is for another size; returns whether it did.
    pub fn check_size(&mut self, c: usize, images: (u32, u32)) -> bool {
        let Some(cam) = self.cameras.get_mut(c) else { return false };
        if let CameraState::Ready(m) = cam.state {
            let calibrated = (m.intrinsics.width, m.intrinsics.height);
            if calibrated != images {
                cam.state = CameraState::SizeMismatch { calibrated, images };
                return true;
            }
        }
        false
    }

    /// The point nearest to every ready camera's optical axis (least
    /// squares): where the rig looks, the subject's place. `None` with fewer
    /// than two ready cameras or parallel axes.
    pub fn focus(&self) -> Option<Point3<f64>> {
        let mut a = Matrix3::zeros();
        let mut b = Vector3::zeros();
        let mut n = 0;
        for m in self.cameras.iter().filter_map(RigCamera::model) {
            let d = m.pose.forward().normalize();
            let p = Matrix3::identity() - d * d.transpose();
            let c = m.pose.center().coords;
            a += p;
            b += p * c;
            n += 1;
        }
        if n < 2 {
            return None;
        }
        a.try_inverse().map(|inv| Point3::from(inv * b))
    }
}

/// Either format: our `calibration.toml` (it has `[[camera]]` tables) or a
/// Pose2Sim `Calib.toml`.
pub fn load_calibration(path: &Path) -> Result<Calibration, RigError> {
    let text = std::fs::read_to_string(path).map_err(|source| RigError::Io { source, path: path.to_path_buf() })?;
    let ours = toml::from_str::<toml::Table>(&text).ok().is_some_and(|t| t.get("camera").is_some_and(|c| c.is_array()));
    if ours {
        gaitrig_core::calibration::parse(&text, path).map_err(RigError::Ours)
    } else {
        parse_pose2sim(&text, path)
    }
}

/// Reads a Pose2Sim `Calib.toml` into our calibration type (model
/// `opencv-brown5`, k3 = 0; a camera whose rotation and translation are all
/// zero gets no extrinsics).
pub fn read_pose2sim(path: &Path) -> Result<Calibration, RigError> {
    let text = std::fs::read_to_string(path).map_err(|source| RigError::Io { source, path: path.to_path_buf() })?;
    parse_pose2sim(&text, path)
}

/// Parses Pose2Sim calibration text; `path` names it in errors.
pub fn parse_pose2sim(text: &str, path: &Path) -> Result<Calibration, RigError> {
    let table: toml::Table =
        toml::from_str(text).map_err(|source| RigError::Toml { source, path: path.to_path_buf() })?;
    let mut cal = Calibration { board: String::new(), created: String::new(), ..Calibration::default() };
    for (key, v) in &table {
        if matches!(key.as_str(), "metadata" | "capture_volume" | "charuco" | "checkerboard") {
            continue;
        }
        let Some(t) = v.as_table() else { continue };
        let field = |field: &'static str, reason: &'static str| RigError::Field {
            camera: key.clone(),
            field,
            reason,
            path: path.to_path_buf(),
        };
        let num = |v: &toml::Value| v.as_float().or_else(|| v.as_integer().map(|i| i as f64));
        let floats = |name: &'static str, n: usize| -> Result<Vec<f64>, RigError> {
            let a = t.get(name).and_then(|v| v.as_array()).ok_or_else(|| field(name, "missing or not an array"))?;
            let out: Vec<f64> = a.iter().filter_map(num).collect();
            if out.len() != a.len() || out.len() < n || out.iter().any(|x| !x.is_finite()) {
                return Err(field(name, "wrong length or not finite numbers"));
            }
            Ok(out)
        };
        if t.get("fisheye").and_then(|v| v.as_bool()).unwrap_or(false) {
            return Err(field("fisheye", "fisheye lenses are not supported"));
        }
        let name = t.get("name").and_then(|v| v.as_str()).unwrap_or(key).to_string();
        let size = floats("size", 2)?;
        let m = t.get("matrix").and_then(|v| v.as_array()).ok_or_else(|| field("matrix", "missing"))?;
        let rows: Vec<Vec<f64>> =
            m.iter().map(|r| r.as_array().map(|r| r.iter().filter_map(num).collect()).unwrap_or_default()).collect();
        if rows.len() != 3 || rows.iter().any(|r| r.len() != 3) {
            return Err(field("matrix", "not a 3x3 matrix"));
        }
        let (fx, fy, cx, cy) = (rows[0][0], rows[1][1], rows[0][2], rows[1][2]);
        if !(fx > 0.0 && fy > 0.0 && fx.is_finite() && fy.is_finite()) {
            return Err(field("matrix", "focal lengths must be positive"));
        }
        if !(size[0] >= 1.0 && size[1] >= 1.0) {
            return Err(field("size", "image size must be positive"));
        }
        let d = floats("distortions", 4)?;
        let r = floats("rotation", 3)?;
        let tr = floats("translation", 3)?;
        let extrinsics = (r.iter().chain(&tr).any(|v| *v != 0.0)).then(|| Extrinsics {
            rvec: [r[0], r[1], r[2]],
            tvec: [tr[0], tr[1], tr[2]],
            rms_px: 0.0,
            date: String::new(),
        });
        cal.cameras.push(CameraCalibration {
            id: name,
            image_width: size[0].round() as u32,
            image_height: size[1].round() as u32,
            model: MODEL_BROWN5.to_string(),
            fx,
            fy,
            cx,
            cy,
            k1: d[0],
            k2: d[1],
            p1: d[2],
            p2: d[3],
            k3: d.get(4).copied().unwrap_or(0.0),
            rms_px: 0.0,
            views: 0,
            date: String::new(),
            extrinsics,
        });
    }
    if cal.cameras.is_empty() {
        return Err(RigError::Empty { path: path.to_path_buf() });
    }
    Ok(cal)
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;
    use gaitrig_core::camera::{CameraPose, Distortion, Intrinsics};

    fn cal() -> Calibration {
        let k = Intrinsics::from_hfov(1920, 1080, 78.0);
        let d = Distortion { k1: -0.12, k2: 0.03, p1: 0.0005, p2: -0.0003, k3: 0.0 };
        let mut cal = Calibration::default();
        for (i, a) in [0.0, 90.0, 200.0].into_iter().enumerate() {
            let mut c = CameraCalibration::new(&format!("cam{i}"), &k, &d, 0.1, 10, "");
            if i < 2 {
                c.extrinsics = Some(Extrinsics::from_pose(&CameraPose::on_rig(a, 0.5, 2.5, 0.9), 0.1, ""));
            }
            cal.upsert(c);
        }
        cal
    }

    #[test]
    fn pose2sim_export_reads_back_as_the_same_rig() {
        let cal = cal();
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("Calib.toml");
        gaitrig_core::calibration::export_pose2sim(&cal, &p).unwrap();
        let back = load_calibration(&p).unwrap();
        let ours = dir.path().join("calibration.toml");
        gaitrig_core::calibration::save(&cal, &ours).unwrap();
        assert_eq!(load_calibration(&ours).unwrap(), cal);
        let ids = ["cam0", "cam1", "cam2"];
        let (a, b) = (Rig::from_calibration(&cal, &ids), Rig::from_calibration(&back, &ids));
        assert_eq!(b.cameras[2].state, CameraState::NoExtrinsics, "zeros are no extrinsics");
        for (x, y) in a.cameras.iter().zip(&b.cameras).take(2) {
            let (mx, my) = (x.model().unwrap(), y.model().unwrap());
            assert!((mx.pose.center() - my.pose.center()).norm() < 1e-9);
            assert!((mx.intrinsics.fx - my.intrinsics.fx).abs() < 1e-9);
            assert!((mx.distortion.k1 - my.distortion.k1).abs() < 1e-12);
        }
    }

    #[test]
    fn a_bad_matrix_names_camera_field_and_file() {
        let text = "[cam_a]\nname = \"a\"\nsize = [640.0, 480.0]\nmatrix = [[1.0, 0.0], [0.0, 1.0]]\n\
                    distortions = [0.0, 0.0, 0.0, 0.0]\nrotation = [0.0, 0.0, 0.0]\ntranslation = [0.0, 0.0, 1.0]\n";
        let e = parse_pose2sim(text, Path::new("/x/Calib.toml")).unwrap_err().to_string();
        assert!(e.contains("cam_a") && e.contains("matrix") && e.ends_with("/x/Calib.toml"), "{e}");
        let e = parse_pose2sim("[metadata]\nerror = 0.0\n", Path::new("c.toml")).unwrap_err().to_string();
        assert!(e.contains("no camera"), "{e}");
    }

    #[test]
    fn the_focus_is_where_the_cameras_look() {
        let rig = Rig::from_calibration(&cal(), &["cam0", "cam1", "cam2"]);
        let f = rig.focus().unwrap();
        assert!((f - Point3::new(0.0, 0.0, 0.9)).norm() < 1e-6, "{f}");
        let mut r = rig.clone();
        assert!(r.check_size(0, (1280, 720)));
        assert!(matches!(r.cameras[0].state, CameraState::SizeMismatch { calibrated: (1920, 1080), .. }));
        assert!(!r.check_size(1, (1920, 1080)));
        assert_eq!(r.ready(), 1);
        assert!(r.focus().is_none());
    }
}
