//! Calibration and undistortion against known synthetic lenses and OpenCV.

use gaitrig::calib::board::BoardSpec;
use gaitrig::calib::board_render::{RenderOptions, render_calibration_set};
use gaitrig::calib::detect::{Detector, sharpness};
use gaitrig::calib::intrinsics::{self, IntrinsicOptions, View, ViewSelector, view_geometry};
use gaitrig::calib::model::{CameraModel, CameraPose, Distortion, Intrinsics};

fn camera(w: u32, h: u32) -> CameraModel {
    CameraModel {
        intrinsics: Intrinsics { cx: (w as f64 - 1.0) / 2.0 + 3.5, cy: (h as f64 - 1.0) / 2.0 - 2.0, ..Intrinsics::from_hfov(w, h, 78.0) },
        distortion: Distortion { k1: -0.12, k2: 0.03, p1: 0.0005, p2: -0.0003, k3: 0.0 },
        pose: CameraPose::on_rig(90.0, 0.6, 2.5, 0.9),
    }
}

fn views(cam: &CameraModel, spec: &BoardSpec, n: usize, opts: &RenderOptions) -> Vec<View> {
    let det = Detector::new(spec).unwrap();
    let (w, h) = (cam.intrinsics.width as usize, cam.intrinsics.height as usize);
    let mut sel = ViewSelector::new();
    for (name, _pose, img) in render_calibration_set(cam, spec, n, opts).unwrap() {
        let Some(d) = det.detect(&img).unwrap() else { continue };
        let s = sharpness(&img, &d).unwrap();
        let g = view_geometry(spec, &d, w, h).unwrap();
        sel.offer(View { name, detection: d, sharpness: s, geometry: g });
    }
    sel.into_views()
}

fn check(cam: &CameraModel, r: &intrinsics::IntrinsicResult, f_tol: f64, c_tol: f64, rms_tol: f64) {
    let (t, e) = (&cam.intrinsics, &r.intrinsics);
    eprintln!("truth {t:?}\nfound {e:?} {:?} rms {:.4}", r.distortion, r.rms_px);
    assert!((e.fx / t.fx - 1.0).abs() < f_tol, "fx {} vs {}", e.fx, t.fx);
    assert!((e.fy / t.fy - 1.0).abs() < f_tol, "fy {} vs {}", e.fy, t.fy);
    assert!((e.cx - t.cx).abs() < c_tol, "cx {} vs {}", e.cx, t.cx);
    assert!((e.cy - t.cy).abs() < c_tol, "cy {} vs {}", e.cy, t.cy);
    assert!(r.rms_px < rms_tol, "rms {}", r.rms_px);
    assert!((r.distortion.k1 - cam.distortion.k1).abs() < 0.02, "k1 {}", r.distortion.k1);
}

#[test]
fn calib_intrinsics_chessboard_clean_renders() {
    let cam = camera(640, 480);
    let spec: BoardSpec = "chessboard:9x6:0.025".parse().unwrap();
    let v = views(&cam, &spec, 24, &RenderOptions::default());
    let r = intrinsics::calibrate("cam0", &spec, &v, 640, 480, IntrinsicOptions::default()).unwrap();
    assert_eq!(r.per_view.len(), v.len());
    check(&cam, &r, 0.005, 2.0, 0.3);
}
