//! Calibrating the synthetic rig: every simulated camera sees a chessboard in
//! known poses through its known lens ([`crate::board_render`]), and
//! the views go through the same detection, selection and OpenCV
//! calibration as real images. `gaitctl calibrate synthetic` and the demo
//! use it; the result can be compared with the truth in
//! [`gaitrig_sim::synthetic::camera_model`].

use crate::board::BoardSpec;
use crate::board_render::{RenderOptions, render_calibration_set};
use crate::detect::{Detector, sharpness};
use crate::intrinsics::{self, IntrinsicOptions, View, ViewSelector, view_geometry};
use gaitrig_core::calibration::{Calibration, CameraCalibration};
use gaitrig_core::config::RigConfig;

/// Errors of the synthetic calibration.
#[derive(Debug, thiserror::Error)]
pub enum SyntheticCalibError {
    /// Board setup.
    #[error(transparent)]
    Board(#[from] crate::board::BoardError),
    /// Detection.
    #[error(transparent)]
    Detect(#[from] crate::detect::DetectError),
    /// Calibration.
    #[error(transparent)]
    Intrinsics(#[from] intrinsics::IntrinsicsError),
}

/// The board the synthetic calibration uses.
pub const SYNTHETIC_BOARD: &str = "chessboard:9x6:0.025";

/// Calibrates the intrinsics of every camera of a synthetic rig from
/// `views` rendered board views each (12 to 20 is plenty), at the camera
/// mode's size; `date` goes into the entries.
pub fn calibrate_rig(rig: &RigConfig, views: usize, date: &str) -> Result<Calibration, SyntheticCalibError> {
    let spec: BoardSpec = SYNTHETIC_BOARD.parse()?;
    let det = Detector::new(&spec)?;
    let mut cal = Calibration { board: spec.to_string(), created: date.to_string(), ..Default::default() };
    for cam in &rig.cameras {
        let model = gaitrig_sim::synthetic::camera_model(rig, cam);
        let opts = RenderOptions { supersample: 2, noise_sigma: 1.0, seed: rig.synthetic.seed, ..Default::default() };
        let mut sel = ViewSelector::new();
        let (w, h) = (cam.mode.width as usize, cam.mode.height as usize);
        for (name, _, img) in render_calibration_set(&model, &spec, views, &opts)? {
            let Some(d) = det.detect(&img)? else { continue };
            let s = sharpness(&img, &d)?;
            if let Some(g) = view_geometry(&spec, &d, w, h) {
                sel.offer(View { name, detection: d, sharpness: s, geometry: g });
            }
        }
        let v = sel.into_views();
        let r =
            intrinsics::calibrate(&cam.id, &spec, &v, cam.mode.width, cam.mode.height, IntrinsicOptions::default())?;
        tracing::info!(camera = %cam.id, rms_px = r.rms_px, views = v.len(), "synthetic camera calibrated");
        cal.upsert(CameraCalibration::new(&cam.id, &r.intrinsics, &r.distortion, r.rms_px, v.len() as u32, date));
    }
    Ok(cal)
}
