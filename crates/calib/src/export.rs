//! Exports of a calibration that need OpenCV: FileStorage YAML, readable by
//! `cv2.FileStorage` and OpenCV's C++ API. (The Pose2Sim TOML export, which
//! needs no OpenCV, is [`gaitrig_core::calibration::export_pose2sim`].)

use gaitrig_core::calibration::{CALIBRATION_VERSION, Calibration, cv_key};
use std::path::{Path, PathBuf};

/// Why an export failed.
#[derive(Debug, thiserror::Error)]
pub enum ExportError {
    /// OpenCV failed.
    #[error("OpenCV FileStorage: {source}: {}", path.display())]
    OpenCv {
        /// The error.
        source: opencv::Error,
        /// The file.
        path: PathBuf,
    },
    /// OpenCV takes only UTF-8 paths.
    #[error("OpenCV needs a UTF-8 path: {}", path.display())]
    NotUtf8 {
        /// The file.
        path: PathBuf,
    },
}

/// Exports to OpenCV FileStorage YAML (readable by `cv2.FileStorage`): a
/// list `cameras` of ids, and per camera a map named after it (non-identifier
/// characters replaced by `_`) with `image_width`, `image_height`,
/// `camera_matrix` (3x3), `distortion_coefficients` (1x5), `rms_px` and,
/// with extrinsics, `rvec`, `tvec` (3x1, world to camera) and `rotation_matrix`.
pub fn export_opencv(cal: &Calibration, path: &Path) -> Result<(), ExportError> {
    use opencv::core::{FileNode_MAP, FileNode_SEQ, FileStorage, FileStorage_WRITE, Mat};
    use opencv::prelude::*;
    let cv = |source| ExportError::OpenCv { source, path: path.to_path_buf() };
    let name = path.to_str().ok_or_else(|| ExportError::NotUtf8 { path: path.to_path_buf() })?;
    let mut fs = FileStorage::new(name, FileStorage_WRITE, "").map_err(cv)?;
    fs.write_str("gaitrig_calibration_version", &CALIBRATION_VERSION.to_string()).map_err(cv)?;
    fs.start_write_struct("cameras", FileNode_SEQ, "").map_err(cv)?;
    for c in &cal.cameras {
        fs.write_str("", &c.id).map_err(cv)?;
    }
    fs.end_write_struct().map_err(cv)?;
    for c in &cal.cameras {
        fs.start_write_struct(&cv_key(&c.id), FileNode_MAP, "").map_err(cv)?;
        fs.write_i32("image_width", c.image_width as i32).map_err(cv)?;
        fs.write_i32("image_height", c.image_height as i32).map_err(cv)?;
        let k = Mat::from_slice_2d(&[[c.fx, 0.0, c.cx], [0.0, c.fy, c.cy], [0.0, 0.0, 1.0]]).map_err(cv)?;
        fs.write_mat("camera_matrix", &k).map_err(cv)?;
        let d = Mat::from_slice_2d(&[[c.k1, c.k2, c.p1, c.p2, c.k3]]).map_err(cv)?;
        fs.write_mat("distortion_coefficients", &d).map_err(cv)?;
        fs.write_f64("rms_px", c.rms_px).map_err(cv)?;
        if let Some(e) = &c.extrinsics {
            let rv = Mat::from_slice_2d(&[[e.rvec[0]], [e.rvec[1]], [e.rvec[2]]]).map_err(cv)?;
            let tv = Mat::from_slice_2d(&[[e.tvec[0]], [e.tvec[1]], [e.tvec[2]]]).map_err(cv)?;
            let r = e.pose().rotation;
            let m = r.matrix();
            let rm = Mat::from_slice_2d(&[
                [m[(0, 0)], m[(0, 1)], m[(0, 2)]],
                [m[(1, 0)], m[(1, 1)], m[(1, 2)]],
                [m[(2, 0)], m[(2, 1)], m[(2, 2)]],
            ])
            .map_err(cv)?;
            fs.write_mat("rvec", &rv).map_err(cv)?;
            fs.write_mat("tvec", &tv).map_err(cv)?;
            fs.write_mat("rotation_matrix", &rm).map_err(cv)?;
        }
        fs.end_write_struct().map_err(cv)?;
    }
    fs.release().map_err(cv)?;
    Ok(())
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use gaitrig_capture::undistort::optimal_new_camera_matrix;
    use gaitrig_core::camera::{Distortion, Intrinsics};
    use opencv::core::{Mat, Rect, Size};
    use opencv::prelude::*;

    /// gaitd's OpenCV-free `optimal_new_camera_matrix` gives OpenCV's
    /// `getOptimalNewCameraMatrix` (to float precision: OpenCV undistorts the
    /// grid in single precision).
    #[test]
    fn optimal_new_camera_matrix_matches_opencv() {
        let lenses = [
            Distortion { k1: -0.12, k2: 0.03, p1: 0.0005, p2: -0.0003, k3: 0.0 },
            Distortion { k1: 0.08, k2: -0.02, p1: -0.001, p2: 0.0007, k3: 0.004 },
            Distortion { k1: -0.3, k2: 0.1, p1: 0.0, p2: 0.0, k3: -0.01 },
        ];
        for (i, d) in lenses.iter().enumerate() {
            let k = Intrinsics {
                fx: 1400.0 + 50.0 * i as f64,
                fy: 1395.0,
                cx: 962.0,
                cy: 538.5,
                width: 1920,
                height: 1080,
            };
            for alpha in [0.0, 0.5, 1.0] {
                let ours = optimal_new_camera_matrix(&k, d, alpha).unwrap();
                let km = Mat::from_slice_2d(&[[k.fx, 0.0, k.cx], [0.0, k.fy, k.cy], [0.0, 0.0, 1.0]]).unwrap();
                let darr = d.as_array();
                let dm = Mat::from_slice(&darr).unwrap();
                let size = Size::new(k.width as i32, k.height as i32);
                let mut roi = Rect::default();
                let cv =
                    opencv::calib3d::get_optimal_new_camera_matrix(&km, &dm, size, alpha, size, Some(&mut roi), false)
                        .unwrap();
                for (r, c) in [(0, 0), (1, 1), (0, 2), (1, 2)] {
                    let want = *cv.at_2d::<f64>(r, c).unwrap();
                    let got = ours[(r as usize, c as usize)];
                    assert!(
                        (got - want).abs() < 1e-3 * want.abs().max(1.0),
                        "lens {i} alpha {alpha} ({r},{c}): ours {got}, OpenCV {want}"
                    );
                }
            }
        }
    }
}
