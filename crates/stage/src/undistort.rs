//! Undistorted keyframe images for the ARA. Each camera's JPEG is decoded,
//! remapped with its calibration and written back as a JPEG (quality 95),
//! with OpenCV doing all three (the reference implementation; offline, speed
//! is secondary). The undistorted image keeps the calibrated camera matrix K
//! (`initUndistortRectifyMap` with new K = K), so an ARA that wants
//! intrinsics uses the calibration's fx, fy, cx, cy as they are. Cameras
//! without a calibration, or whose calibration is for another image size,
//! are passed on raw and named in [`ImageUndistorter::raw_cameras`].

use std::collections::{BTreeSet, HashMap};

use opencv::core::{Mat, Scalar, Size, Vector};
use opencv::prelude::*;

use super::StageError;
use gaitrig_core::calibration::Calibration;

/// Per-camera remap tables, built once.
pub struct ImageUndistorter {
    maps: HashMap<String, (Mat, Mat, u32, u32)>,
    raw: BTreeSet<String>,
}

impl std::fmt::Debug for ImageUndistorter {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("ImageUndistorter").field("cameras", &self.maps.keys().collect::<Vec<_>>()).finish()
    }
}

fn cv(camera: &str, e: opencv::Error) -> StageError {
    StageError::Undistort { camera: camera.to_string(), source: e }
}

impl ImageUndistorter {
    /// The tables of every camera of `cal`.
    pub fn new(cal: &Calibration) -> Result<ImageUndistorter, StageError> {
        let mut maps = HashMap::new();
        for c in &cal.cameras {
            let k = c.intrinsics().matrix();
            let km = Mat::from_slice_2d(&[
                [k[(0, 0)], k[(0, 1)], k[(0, 2)]],
                [k[(1, 0)], k[(1, 1)], k[(1, 2)]],
                [k[(2, 0)], k[(2, 1)], k[(2, 2)]],
            ])
            .map_err(|e| cv(&c.id, e))?;
            let d = c.distortion().as_array();
            let dm = Mat::from_slice(&d).map_err(|e| cv(&c.id, e))?;
            let (mut m1, mut m2) = (Mat::default(), Mat::default());
            opencv::calib3d::init_undistort_rectify_map(
                &km,
                &dm,
                &Mat::default(),
                &km,
                Size::new(c.image_width as i32, c.image_height as i32),
                opencv::core::CV_16SC2,
                &mut m1,
                &mut m2,
            )
            .map_err(|e| cv(&c.id, e))?;
            maps.insert(c.id.clone(), (m1, m2, c.image_width, c.image_height));
        }
        Ok(ImageUndistorter { maps, raw: BTreeSet::new() })
    }

    /// The undistorted JPEG of `camera`'s frame, or `None` when the camera
    /// has no calibration for this image size (the raw JPEG is then used).
    pub fn apply(&mut self, camera: &str, jpeg: &[u8]) -> Result<Option<Vec<u8>>, StageError> {
        let size = gaitrig_core::source::mjpeg::dimensions(jpeg);
        let Some((m1, m2, w, h)) = self.maps.get(camera) else {
            self.raw.insert(camera.to_string());
            return Ok(None);
        };
        if size != Some((*w, *h)) {
            self.raw.insert(camera.to_string());
            return Ok(None);
        }
        let src = opencv::imgcodecs::imdecode(&Vector::<u8>::from_slice(jpeg), opencv::imgcodecs::IMREAD_COLOR)
            .map_err(|e| cv(camera, e))?;
        let mut dst = Mat::default();
        opencv::imgproc::remap(
            &src,
            &mut dst,
            m1,
            m2,
            opencv::imgproc::INTER_LINEAR,
            opencv::core::BORDER_CONSTANT,
            Scalar::all(0.0),
        )
        .map_err(|e| cv(camera, e))?;
        let mut out = Vector::<u8>::new();
        let params = Vector::<i32>::from_slice(&[opencv::imgcodecs::IMWRITE_JPEG_QUALITY, 95]);
        opencv::imgcodecs::imencode(".jpg", &dst, &mut out, &params).map_err(|e| cv(camera, e))?;
        Ok(Some(out.to_vec()))
    }

    /// Cameras whose images went to the ARA raw (no calibration for them).
    pub fn raw_cameras(&self) -> Vec<String> {
        self.raw.iter().cloned().collect()
    }
}
