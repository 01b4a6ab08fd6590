//! Calibration and undistortion against known synthetic lenses and OpenCV.

#![allow(clippy::unwrap_used, clippy::too_many_arguments)]

use gaitrig::calib::board::BoardSpec;
use gaitrig::calib::board_render::{RenderOptions, render_calibration_set};
use gaitrig::calib::detect::{Detector, sharpness};
use gaitrig::calib::intrinsics::{self, IntrinsicOptions, View, ViewSelector, view_geometry};
use gaitrig::calib::model::{CameraModel, CameraPose, Distortion, Intrinsics};
use std::path::Path;

fn camera(w: u32, h: u32) -> CameraModel {
    CameraModel {
        intrinsics: Intrinsics {
            cx: (w as f64 - 1.0) / 2.0 + 3.5,
            cy: (h as f64 - 1.0) / 2.0 - 2.0,
            ..Intrinsics::from_hfov(w, h, 78.0)
        },
        distortion: Distortion { k1: -0.12, k2: 0.03, p1: 0.0005, p2: -0.0003, k3: 0.0 },
        pose: CameraPose::on_rig(90.0, 0.6, 2.5, 0.9),
    }
}

fn views(cam: &CameraModel, spec: &BoardSpec, n: usize, opts: &RenderOptions) -> Vec<View> {
    let det = Detector::new(spec).unwrap();
    let (w, h) = (cam.intrinsics.width as usize, cam.intrinsics.height as usize);
    let mut sel = ViewSelector::new();
    for (name, _pose, img) in render_calibration_set(cam, spec, n, opts).unwrap() {
        let Some(d) = det.detect(&img).unwrap() else {
            continue;
        };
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

#[test]
fn calib_intrinsics_charuco_clean_renders() {
    let cam = camera(640, 480);
    let spec: BoardSpec = "charuco:7x5:0.04:0.03:DICT_4X4_50".parse().unwrap();
    let v = views(&cam, &spec, 24, &RenderOptions::default());
    let r = intrinsics::calibrate("cam0", &spec, &v, 640, 480, IntrinsicOptions::default()).unwrap();
    // The photo policy's views give fx within 0.63 % here (chessboard: 0.5 %).
    check(&cam, &r, 0.01, 2.0, 0.3);
}

/// Stated bounds with sensor noise (sigma 3 grey levels) and a 0.8 px blur:
/// fx, fy within 1%, cx, cy within 4 px, RMS under 0.5 px.
#[test]
fn calib_intrinsics_with_noise_and_blur() {
    let cam = camera(640, 480);
    let spec: BoardSpec = "chessboard:9x6:0.025".parse().unwrap();
    let opts = RenderOptions { noise_sigma: 3.0, blur_sigma: 0.8, seed: 7, ..Default::default() };
    let v = views(&cam, &spec, 24, &opts);
    let r = intrinsics::calibrate("cam0", &spec, &v, 640, 480, IntrinsicOptions::default()).unwrap();
    check(&cam, &r, 0.01, 4.0, 0.5);
}

#[test]
fn calib_degenerate_sets_are_refused_with_reasons() {
    let cam = camera(640, 480);
    let spec: BoardSpec = "chessboard:9x6:0.025".parse().unwrap();
    let all = views(&cam, &spec, 24, &RenderOptions::default());
    let e = intrinsics::calibrate("cam0", &spec, &all[..3], 640, 480, IntrinsicOptions::default()).unwrap_err();
    assert!(e.to_string().contains("3 usable views"), "{e}");
    // Only fronto-parallel views (tilt below the threshold).
    let flat: Vec<View> = all
        .iter()
        .filter(|v| v.geometry.tilt_x_deg.abs().max(v.geometry.tilt_y_deg.abs()) < intrinsics::FRONTO_DEG)
        .cloned()
        .collect();
    let mut flat6 = Vec::new();
    while flat6.len() < 6 && !flat.is_empty() {
        flat6.push(flat[flat6.len() % flat.len()].clone());
    }
    let e = intrinsics::check_views("cam0", &flat6).unwrap_err();
    assert!(e.to_string().contains("fronto-parallel"), "{e}");
    // Views only in the left half of the image: poor coverage, and the message names the right side.
    let left: Vec<View> = all.iter().filter(|v| v.geometry.cells.iter().all(|c| c.0 < 2)).cloned().collect();
    let mut left6 = left.clone();
    while left6.len() < 6 && !left.is_empty() {
        left6.push(left[0].clone());
    }
    if !left6.is_empty() {
        let e = intrinsics::check_views("cam0", &left6).unwrap_err();
        assert!(e.to_string().contains("right"), "{e}");
    }
}

mod undistortion {
    use super::*;
    use gaitrig::calib::board::BoardPattern;
    use gaitrig::calib::board_render::{GrayImage, LensRays, render_board};
    use gaitrig::calib::undistort::jpeg::Subsampling;
    use gaitrig::calib::undistort::{OutputChroma, Undistorter, optimal_new_camera_matrix, output_layout};
    use nalgebra::{Isometry3, Matrix3, Translation3, UnitQuaternion, Vector3};
    use opencv::core::{Mat, Scalar};
    use opencv::prelude::*;

    /// A distorted view of a chessboard filling most of the image, through `cam`.
    fn scene(cam: &CameraModel, spec: &BoardSpec, supersample: u32) -> GrayImage {
        let k = &cam.intrinsics;
        let cam0 =
            CameraModel { pose: CameraPose { rotation: Default::default(), translation: Default::default() }, ..*cam };
        let (lo, hi) = spec.extent();
        let width_m = hi.x - lo.x;
        let dist = width_m * k.fx / (1.1 * k.width as f64);
        let rot = nalgebra::Rotation3::from_euler_angles(0.15, -0.1, 0.05);
        let c = spec.center();
        let t = Vector3::new(0.0, 0.0, dist) - rot * Vector3::new(c.x, c.y, 0.0);
        let pose = Isometry3::from_parts(Translation3::from(t), UnitQuaternion::from_rotation_matrix(&rot));
        let opts = RenderOptions { supersample, ..Default::default() };
        render_board(&cam0, &LensRays::new(&cam0), &BoardPattern::new(spec).unwrap(), &pose, &opts)
    }

    /// A colour 4:2:2 JPEG of the scene (board tinted by position so chroma varies).
    fn jpeg_of(img: &GrayImage) -> Vec<u8> {
        let (w, h) = (img.width, img.height);
        let mut rgb = vec![0u8; w * h * 3];
        for y in 0..h {
            for x in 0..w {
                let g = img.data[y * w + x] as f64;
                let i = (y * w + x) * 3;
                rgb[i] = (g * (0.6 + 0.4 * x as f64 / w as f64)).min(255.0) as u8;
                rgb[i + 1] = g as u8;
                rgb[i + 2] = (g * (0.6 + 0.4 * y as f64 / h as f64)).min(255.0) as u8;
            }
        }
        let image = turbojpeg::Image {
            pixels: rgb.as_slice(),
            width: w,
            pitch: w * 3,
            height: h,
            format: turbojpeg::PixelFormat::RGB,
        };
        turbojpeg::compress(image, 92, turbojpeg::Subsamp::Sub2x1).unwrap().to_vec()
    }

    fn mat_u8(data: &[u8], w: usize, h: usize) -> Mat {
        assert_eq!(data.len(), w * h);
        Mat::from_slice(data).unwrap().reshape(1, h as i32).unwrap().try_clone().unwrap()
    }

    fn mat_f32(data: &[f32], h: usize) -> Mat {
        Mat::from_slice(data).unwrap().reshape(1, h as i32).unwrap().try_clone().unwrap()
    }

    fn psnr(a: &[u8], b: &[u8]) -> f64 {
        let mse: f64 = a.iter().zip(b).map(|(&x, &y)| (x as f64 - y as f64).powi(2)).sum::<f64>() / a.len() as f64;
        if mse == 0.0 { f64::INFINITY } else { 10.0 * (255.0f64 * 255.0 / mse).log10() }
    }

    fn cv_remap(
        src: &[u8],
        sw: usize,
        sh: usize,
        mx: &[f32],
        my: &[f32],
        ow: usize,
        oh: usize,
        border: f64,
    ) -> Vec<u8> {
        let s = mat_u8(src, sw, sh);
        let (m1, m2) = (mat_f32(mx, oh), mat_f32(my, oh));
        let mut dst = Mat::default();
        opencv::imgproc::remap(
            &s,
            &mut dst,
            &m1,
            &m2,
            opencv::imgproc::INTER_LINEAR,
            opencv::core::BORDER_CONSTANT,
            Scalar::all(border),
        )
        .unwrap();
        assert_eq!((dst.cols() as usize, dst.rows() as usize), (ow, oh));
        dst.data_bytes().unwrap().to_vec()
    }

    fn matrix_mat(m: &Matrix3<f64>) -> Mat {
        Mat::from_slice_2d(&[
            [m[(0, 0)], m[(0, 1)], m[(0, 2)]],
            [m[(1, 0)], m[(1, 1)], m[(1, 2)]],
            [m[(2, 0)], m[(2, 1)], m[(2, 2)]],
        ])
        .unwrap()
    }

    /// A 4:2:2 JPEG undistorted to `chroma` (4:2:2 or 4:2:0 output), every
    /// plane against OpenCV's remap of the same decoded plane with the same maps.
    fn check_against_opencv(w: u32, h: u32, supersample: u32, chroma: OutputChroma) {
        let cam = camera(w, h);
        let spec: BoardSpec = "chessboard:15x9:0.03".parse().unwrap();
        let jpeg = jpeg_of(&scene(&cam, &spec, supersample));
        let (k, d) = (cam.intrinsics, cam.distortion);
        let nk = optimal_new_camera_matrix(&k, &d, 0.5).unwrap();
        let mut u = Undistorter::with_chroma(&k, &d, nk, chroma);
        let mut out = vec![0u8; u.output_len(Subsampling::S422)];
        let layout = u.process(&jpeg, &mut out).unwrap();
        let out_ss = chroma.output_for(Subsampling::S422);
        assert_eq!(layout, output_layout(w as usize, h as usize, out_ss));
        // Fused (what `process` ran) and unfused agree bit for bit.
        let mut unfused = vec![0u8; out.len()];
        u.process_unfused(&jpeg, &mut unfused).unwrap();
        assert!(out == unfused, "{chroma:?}: fused and unfused differ");
        // Reference: the same decoded planes through OpenCV's remap with the same maps.
        let yuv = turbojpeg::decompress_to_yuv(&jpeg).unwrap();
        let (yw, yh) = (w as usize, h as usize);
        let (cw, ch) = (yw / 2, yh);
        let planes = [(0usize, yw, yh, 0.0), (yw * yh, cw, ch, 128.0), (yw * yh + cw * ch, cw, ch, 128.0)];
        let maps = u.maps(Subsampling::S422).to_vec();
        for (i, &(off, pw, ph, border)) in planes.iter().enumerate() {
            let src = &yuv.pixels[off..off + pw * ph];
            let (mx, my) = maps[i].to_float_maps();
            let (ow, oh) = out_ss.plane_size(i, yw, yh);
            let reference = cv_remap(src, pw, ph, &mx, &my, ow, oh, border);
            let ours = &out[layout.planes[i].offset as usize..][..ow * oh];
            let p = psnr(ours, &reference);
            eprintln!(
                "{w}x{h} {chroma:?} plane {i} ({ow}x{oh} from {pw}x{ph}): PSNR vs OpenCV remap, same maps: {p:.1} dB"
            );
            assert!(p >= 40.0, "{chroma:?} plane {i}: PSNR {p:.1} dB");
        }
        // And the luma plane against OpenCV's own exact maps (initUndistortRectifyMap).
        let (mut m1, mut m2) = (Mat::default(), Mat::default());
        let darr = d.as_array();
        opencv::calib3d::init_undistort_rectify_map(
            &matrix_mat(&k.matrix()),
            &Mat::from_slice(&darr).unwrap(),
            &Mat::default(),
            &matrix_mat(&nk),
            opencv::core::Size::new(w as i32, h as i32),
            opencv::core::CV_32FC1,
            &mut m1,
            &mut m2,
        )
        .unwrap();
        let s = mat_u8(&yuv.pixels[..yw * yh], yw, yh);
        let mut dst = Mat::default();
        opencv::imgproc::remap(
            &s,
            &mut dst,
            &m1,
            &m2,
            opencv::imgproc::INTER_LINEAR,
            opencv::core::BORDER_CONSTANT,
            Scalar::all(0.0),
        )
        .unwrap();
        let p = psnr(&out[..yw * yh], dst.data_bytes().unwrap());
        eprintln!("{w}x{h} luma: PSNR vs OpenCV initUndistortRectifyMap + remap: {p:.1} dB");
        assert!(p >= 40.0, "luma vs OpenCV's exact maps: {p:.1} dB");
    }

    #[test]
    fn calib_undistort_matches_opencv_remap_640() {
        check_against_opencv(640, 480, 3, OutputChroma::S422);
    }

    #[test]
    fn calib_undistort_matches_opencv_remap_1080p() {
        check_against_opencv(1920, 1080, 1, OutputChroma::S422);
    }

    #[test]
    fn calib_undistort_420_matches_opencv_remap_640() {
        check_against_opencv(640, 480, 3, OutputChroma::S420);
    }

    #[test]
    fn calib_undistort_420_matches_opencv_remap_1080p() {
        check_against_opencv(1920, 1080, 1, OutputChroma::S420);
    }

    /// Rows and columns of chessboard corners: RMS distance from their
    /// total-least-squares lines, px (the worst line).
    fn worst_line_rms(img: &GrayImage, spec: &BoardSpec) -> f64 {
        let det = Detector::new(spec).unwrap().detect(img).unwrap().expect("board found");
        let BoardSpec::Chessboard { cols, rows, .. } = spec else { unreachable!() };
        let (cols, rows) = (*cols as usize, *rows as usize);
        let mut worst: f64 = 0.0;
        let mut line = |pts: Vec<(f64, f64)>| {
            let n = pts.len() as f64;
            let (mx, my) = pts.iter().fold((0.0, 0.0), |a, p| (a.0 + p.0 / n, a.1 + p.1 / n));
            let (mut sxx, mut sxy, mut syy) = (0.0, 0.0, 0.0);
            for p in &pts {
                let (dx, dy) = (p.0 - mx, p.1 - my);
                sxx += dx * dx;
                sxy += dx * dy;
                syy += dy * dy;
            }
            // Smallest eigenvalue of the scatter matrix = sum of squared normal distances.
            let tr = sxx + syy;
            let det = sxx * syy - sxy * sxy;
            let lmin = tr / 2.0 - ((tr * tr / 4.0 - det).max(0.0)).sqrt();
            worst = worst.max((lmin / n).sqrt());
        };
        for j in 0..rows {
            line((0..cols).map(|i| det.points[j * cols + i]).collect());
        }
        for i in 0..cols {
            line((0..rows).map(|j| det.points[j * cols + i]).collect());
        }
        worst
    }

    #[test]
    fn calib_undistorted_grid_lines_are_straight() {
        let (w, h) = (800u32, 600u32);
        let cam = CameraModel { distortion: Distortion { k1: -0.3, k2: 0.09, ..cam_d() }, ..camera(w, h) };
        let spec: BoardSpec = "chessboard:11x7:0.03".parse().unwrap();
        let img = scene(&cam, &spec, 3);
        let before = worst_line_rms(&img, &spec);
        let gray_jpeg = {
            let image = turbojpeg::Image {
                pixels: img.data.as_slice(),
                width: img.width,
                pitch: img.width,
                height: img.height,
                format: turbojpeg::PixelFormat::GRAY,
            };
            turbojpeg::compress(image, 95, turbojpeg::Subsamp::Gray).unwrap().to_vec()
        };
        let (k, d) = (cam.intrinsics, cam.distortion);
        // Baseline: the same scene rendered through an ideal pinhole with the output camera matrix.
        let nk = optimal_new_camera_matrix(&k, &d, 0.0).unwrap();
        let ideal_k =
            Intrinsics { width: w, height: h, fx: nk[(0, 0)], fy: nk[(1, 1)], cx: nk[(0, 2)], cy: nk[(1, 2)] };
        let ideal = CameraModel { intrinsics: ideal_k, distortion: Distortion::default(), ..cam };
        let baseline = worst_line_rms(&scene(&ideal, &spec, 3), &spec);
        assert!(before > 2.0, "the lens visibly bends lines ({before} px)");
        // A grey JPEG (grey output), and a colour 4:2:2 JPEG undistorted to 4:2:0
        // and to 4:2:2: the luma plane's lines are straight.
        let cases = [
            ("grey", gray_jpeg, Subsampling::Gray, OutputChroma::S420),
            ("4:2:2 to 4:2:0", jpeg_of(&img), Subsampling::S422, OutputChroma::S420),
            ("4:2:2 to 4:2:2", jpeg_of(&img), Subsampling::S422, OutputChroma::S422),
        ];
        for (name, jpeg, ss, chroma) in cases {
            let mut u = Undistorter::with_chroma(&k, &d, nk, chroma);
            let mut out = vec![0u8; u.output_len(ss)];
            let layout = u.process(&jpeg, &mut out).unwrap();
            assert_eq!(layout.pixel_format, chroma.output_for(ss).fourcc());
            let after = worst_line_rms(
                &GrayImage { width: w as usize, height: h as usize, data: out[..(w * h) as usize].to_vec() },
                &spec,
            );
            eprintln!(
                "{name}: worst RMS distance from a straight line: distorted {before:.2} px, undistorted {after:.3} px, ideal pinhole render {baseline:.3} px"
            );
            // Straight within the corner detector's own scatter on an ideal render.
            assert!(
                after < 0.2 && after < 1.6 * baseline,
                "{name}: undistorted lines are straight ({after} px, ideal {baseline} px)"
            );
        }
    }

    fn cam_d() -> Distortion {
        Distortion::default()
    }
}

mod extrinsic {
    use super::*;
    use gaitrig::calib::board::BoardPattern;
    use gaitrig::calib::board_render::{LensRays, render_board};
    use gaitrig::calib::extrinsics::{self, ExtrinsicCamera, floor_board_to_world};
    use nalgebra::{Isometry3, Point3, Translation3, UnitQuaternion, Vector2, Vector3};

    fn run(opts: RenderOptions, pos_tol_m: f64, rot_tol_deg: f64) {
        let spec: BoardSpec = "charuco:7x5:0.1:0.06:DICT_4X4_50".parse().unwrap();
        let pattern = BoardPattern::new(&spec).unwrap();
        let k = Intrinsics::from_hfov(1024, 768, 78.0);
        let lenses = [
            Distortion { k1: -0.12, k2: 0.03, p1: 0.0005, p2: -0.0003, k3: 0.0 },
            Distortion { k1: -0.1, k2: 0.02, p1: -0.0004, p2: 0.0002, k3: 0.0 },
            Distortion { k1: -0.13, k2: 0.035, p1: 0.0003, p2: 0.0004, k3: 0.0 },
        ];
        let truth: Vec<CameraModel> = [(20.0, 1.3), (140.0, 1.5), (260.0, 1.2)]
            .iter()
            .zip(lenses)
            .map(|(&(a, hgt), d): (&(f64, f64), Distortion)| {
                let ar = a.to_radians();
                let pos = Point3::new(2.0 * ar.cos(), 2.0 * ar.sin(), hgt);
                CameraModel { intrinsics: k, distortion: d, pose: CameraPose::look_at(pos, Point3::new(0.0, 0.0, 0.0)) }
            })
            .collect();
        let w0 = floor_board_to_world(&spec, Vector2::zeros());
        let shift = |x: f64, y: f64, yaw_deg: f64| {
            Isometry3::from_parts(
                Translation3::new(x, y, 0.0),
                UnitQuaternion::from_axis_angle(&Vector3::z_axis(), yaw_deg.to_radians()),
            ) * w0
        };
        let placements = [w0, shift(0.35, 0.2, 25.0), shift(-0.3, -0.25, -40.0)];
        let det = Detector::new(&spec).unwrap();
        let mut views = Vec::new();
        for (p, place) in placements.iter().enumerate() {
            let mut row = Vec::new();
            for (c, cam) in truth.iter().enumerate() {
                let img = render_board(
                    cam,
                    &LensRays::new(cam),
                    &pattern,
                    place,
                    &RenderOptions { seed: (p * 10 + c) as u64, ..opts },
                );
                row.push(det.detect(&img).unwrap());
            }
            views.push(row);
        }
        let cams: Vec<ExtrinsicCamera> = truth
            .iter()
            .enumerate()
            .map(|(i, t)| ExtrinsicCamera {
                id: format!("cam{i}"),
                intrinsics: t.intrinsics,
                distortion: t.distortion,
                configured_position: Some(t.pose.center() + Vector3::new(0.05, -0.03, 0.02)),
            })
            .collect();
        let r = extrinsics::calibrate(&spec, &cams, &views, Vector2::zeros()).unwrap();
        eprintln!("RMS {:.3} px before refinement, {:.3} px after", r.initial_rms_px, r.rms_px);
        assert!(r.rms_px <= r.initial_rms_px + 1e-9);
        for (c, t) in r.cameras.iter().zip(&truth) {
            let dpos = (c.pose.center() - t.pose.center()).norm();
            let drot = (c.pose.rotation * t.pose.rotation.inverse()).angle().to_degrees();
            eprintln!(
                "{}: position error {:.2} mm, orientation error {:.3} deg, RMS {:.3} px, {} views, {:.3} m from configured",
                c.id,
                dpos * 1e3,
                drot,
                c.rms_px,
                c.views,
                c.offset_from_configured_m.unwrap()
            );
            assert!(dpos < pos_tol_m, "{} position off by {dpos} m", c.id);
            assert!(drot < rot_tol_deg, "{} orientation off by {drot} deg", c.id);
            assert!((c.offset_from_configured_m.unwrap() - 0.0616).abs() < 0.01);
        }
    }

    #[test]
    fn calib_extrinsics_clean_renders_within_5mm_and_0_2deg() {
        run(RenderOptions { supersample: 3, ..Default::default() }, 0.005, 0.2);
    }

    /// Stated bounds with noise (sigma 2) and blur (0.5 px): 15 mm, 0.5 deg.
    #[test]
    fn calib_extrinsics_with_noise_and_blur() {
        run(RenderOptions { supersample: 3, noise_sigma: 2.0, blur_sigma: 0.5, ..Default::default() }, 0.015, 0.5);
    }
}

mod cli_and_storage {
    use super::*;
    use std::process::Command;

    fn write_png(path: &std::path::Path, img: &gaitrig::calib::board_render::GrayImage) {
        use opencv::prelude::*;
        let m = opencv::core::Mat::from_slice(&img.data)
            .unwrap()
            .reshape(1, img.height as i32)
            .unwrap()
            .try_clone()
            .unwrap();
        assert!(opencv::imgcodecs::imwrite(path.to_str().unwrap(), &m, &opencv::core::Vector::new()).unwrap());
    }

    /// `gaitctl calibrate intrinsics --images`: writes calibration.toml and both
    /// exports; cv2.FileStorage reads the YAML back; a rig whose camera mode has
    /// another size makes it refuse and leaves the existing file alone.
    #[test]
    fn calib_cli_intrinsics_from_images_with_exports() {
        let cam = camera(640, 480);
        let spec: BoardSpec = "chessboard:9x6:0.025".parse().unwrap();
        let dir = tempfile::tempdir().unwrap();
        let imgs = dir.path().join("views");
        std::fs::create_dir_all(&imgs).unwrap();
        for (name, _, img) in render_calibration_set(&cam, &spec, 18, &RenderOptions::default()).unwrap() {
            write_png(&imgs.join(format!("{name}.png")), &img);
        }
        let out = dir.path().join("calibration.toml");
        let yml = dir.path().join("calib.yml");
        let p2s = dir.path().join("Calib.toml");
        let run = |config: &std::path::Path| {
            Command::new(env!("CARGO_BIN_EXE_gaitctl"))
                .args(["--config", config.to_str().unwrap(), "calibrate", "intrinsics", "--camera", "cam0", "--images"])
                .arg(&imgs)
                .args(["--board", "chessboard:9x6:0.025", "--out"])
                .arg(&out)
                .arg("--export-opencv")
                .arg(&yml)
                .arg("--export-pose2sim")
                .arg(&p2s)
                .output()
                .unwrap()
        };
        let o = run(&dir.path().join("no-rig.toml"));
        let stdout = String::from_utf8_lossy(&o.stdout);
        assert!(o.status.success(), "{stdout}\n{}", String::from_utf8_lossy(&o.stderr));
        assert!(stdout.contains("reprojection RMS"), "{stdout}");
        let cal = gaitrig::calib::store::load(&out).unwrap();
        let c = cal.camera("cam0").unwrap();
        assert_eq!((c.image_width, c.image_height), (640, 480));
        assert!((c.fx / cam.intrinsics.fx - 1.0).abs() < 0.005);
        let p2s_text = std::fs::read_to_string(&p2s).unwrap();
        let parsed: toml::Table = toml::from_str(&p2s_text).unwrap();
        assert_eq!(parsed["cam0"]["size"].as_array().unwrap().len(), 2);
        assert_eq!(parsed["cam0"]["distortions"].as_array().unwrap().len(), 4);
        // cv2 reads the FileStorage YAML.
        if std::env::var_os("GAITRIG_SKIP_PYTHON").is_none() {
            let script = format!(
                "import cv2\nfs = cv2.FileStorage({:?}, cv2.FILE_STORAGE_READ)\nn = fs.getNode('cam0')\nk = n.getNode('camera_matrix').mat()\nd = n.getNode('distortion_coefficients').mat()\nprint(k[0,0], k[1,2], d.shape[1], int(n.getNode('image_width').real()))\n",
                yml.to_str().unwrap()
            );
            let py = Command::new("python3")
                .args(["-c", &script])
                .output()
                .expect("python3 (with opencv-python-headless or python3-opencv)");
            assert!(py.status.success(), "cv2 could not read the export: {}", String::from_utf8_lossy(&py.stderr));
            let vals: Vec<f64> =
                String::from_utf8_lossy(&py.stdout).split_whitespace().map(|v| v.parse().unwrap()).collect();
            assert!((vals[0] - c.fx).abs() < 1e-6 && (vals[1] - c.cy).abs() < 1e-6, "{vals:?}");
            assert_eq!((vals[2], vals[3]), (5.0, 640.0));
        }
        // The synthetic rig runs cam0 at 1920x1080: refused, and the file is untouched.
        let before = std::fs::read_to_string(&out).unwrap();
        let rig = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("firmware-config/synthetic.toml");
        let o = run(&rig);
        assert!(!o.status.success());
        let err = String::from_utf8_lossy(&o.stderr);
        assert!(err.contains("640x480") && err.contains("1920x1080") && err.contains("cam0"), "{err}");
        assert_eq!(std::fs::read_to_string(&out).unwrap(), before);
    }

    /// `gaitctl calibrate intrinsics --recording`: board views recorded as an
    /// MCAP by the real writer (each view held for 10 frames, as a slowly moved
    /// board would be) calibrate cam0; a camera the recording lacks is an
    /// error that names the file.
    #[test]
    fn calib_cli_intrinsics_from_recording() {
        use gaitrig::clock::MonoNs;
        use gaitrig::record::writer::{McapFileWriter, WriterOptions};
        let cam = camera(640, 480);
        let spec: BoardSpec = "chessboard:9x6:0.025".parse().unwrap();
        let dir = tempfile::tempdir().unwrap();
        let rec = dir.path().join("board.mcap");
        let mut w = McapFileWriter::create(&rec, "version = 1", WriterOptions::default()).unwrap();
        let ch = w.add_camera("cam0", 0, 640, 480, u32::from_le_bytes(*b"MJPG"), 0).unwrap();
        let mut seq = 0u64;
        for (_, _, img) in render_calibration_set(&cam, &spec, 18, &RenderOptions::default()).unwrap() {
            let image = turbojpeg::Image {
                pixels: img.data.as_slice(),
                width: img.width,
                pitch: img.width,
                height: img.height,
                format: turbojpeg::PixelFormat::GRAY,
            };
            let jpeg = turbojpeg::compress(image, 95, turbojpeg::Subsamp::Gray).unwrap();
            for _ in 0..10 {
                let mut msg = vec![0u8; gaitrig::record::proto::IMAGE_PREFIX_RESERVE];
                msg.extend_from_slice(&jpeg);
                let start = gaitrig::record::proto::write_image_prefix(&mut msg, 0, "cam0", jpeg.len()).unwrap();
                let t = MonoNs(1_000_000_000 + seq * 16_666_667);
                w.write_frame(ch, seq, t, t.0 + 1000, &msg[start..], t).unwrap();
                seq += 1;
            }
        }
        w.finish(&[]).unwrap();
        let out = dir.path().join("calibration.toml");
        let run = |camera: &str| {
            Command::new(env!("CARGO_BIN_EXE_gaitctl"))
                .args(["--config", dir.path().join("no-rig.toml").to_str().unwrap(), "calibrate", "intrinsics"])
                .args(["--camera", camera, "--recording"])
                .arg(&rec)
                .args(["--board", "chessboard:9x6:0.025", "--out"])
                .arg(&out)
                .output()
                .unwrap()
        };
        let o = run("cam0");
        let stdout = String::from_utf8_lossy(&o.stdout);
        assert!(o.status.success(), "{stdout}\n{}", String::from_utf8_lossy(&o.stderr));
        assert!(stdout.contains("frame 170"), "every 10th frame is looked at: {stdout}");
        let c = gaitrig::calib::store::load(&out).unwrap();
        let c = c.camera("cam0").unwrap();
        assert_eq!((c.image_width, c.image_height), (640, 480));
        assert!((c.fx / cam.intrinsics.fx - 1.0).abs() < 0.005, "fx {} vs {}", c.fx, cam.intrinsics.fx);
        assert!((c.cx - cam.intrinsics.cx).abs() < 2.0 && (c.cy - cam.intrinsics.cy).abs() < 2.0);
        let o = run("cam9");
        assert!(!o.status.success());
        let err = String::from_utf8_lossy(&o.stderr);
        assert!(err.contains("cam9") && err.contains("board.mcap"), "{err}");
    }

    #[test]
    fn calib_check_against_refuses_size_mismatch() {
        let rig = gaitrig::config::load(
            &std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("firmware-config/synthetic.toml"),
        )
        .unwrap();
        let mut cal = gaitrig::calib::store::Calibration::default();
        let k = Intrinsics::from_hfov(1920, 1080, 78.0);
        cal.upsert(gaitrig::calib::store::CameraCalibration::new("cam0", &k, &Distortion::default(), 0.1, 10, "d"));
        let p = std::path::Path::new("calibration.toml");
        let r = gaitrig::calib::store::check_against(&cal, &rig, p).unwrap();
        assert_eq!(r.calibrated, vec!["cam0".to_string()]);
        assert!(r.uncalibrated.contains(&"cam1".to_string()));
        let k2 = Intrinsics::from_hfov(1280, 720, 78.0);
        cal.upsert(gaitrig::calib::store::CameraCalibration::new("cam1", &k2, &Distortion::default(), 0.1, 10, "d"));
        let e = gaitrig::calib::store::check_against(&cal, &rig, p).unwrap_err().to_string();
        assert!(e.contains("cam1") && e.contains("1280x720") && e.contains("1920x1080"), "{e}");
    }
}

mod pool {
    use super::*;
    use gaitrig::calib::undistort::jpeg::Subsampling;
    use gaitrig::calib::undistort::pool::{PoolCamera, PoolConfig, UndistortPool, VecSink};
    use gaitrig::calib::undistort::{OutputChroma, Undistorter};
    use gaitrig::clock::{Clock, SystemClock};
    use gaitrig::daemon::tap::FrameTap;
    use gaitrig::publish::header::FrameHeader;
    use gaitrig_core::image::ImageHeader as ImageHeaderAlias;
    use std::sync::Arc;
    use std::time::Duration;

    fn jpeg(w: usize, h: usize, seed: u8) -> Vec<u8> {
        let rgb: Vec<u8> = (0..w * h * 3)
            .map(|i| ((i / 3 % w) as u8).wrapping_mul(3).wrapping_add(seed).wrapping_add((i / 3 / w) as u8))
            .collect();
        let image = turbojpeg::Image {
            pixels: rgb.as_slice(),
            width: w,
            pitch: w * 3,
            height: h,
            format: turbojpeg::PixelFormat::RGB,
        };
        turbojpeg::compress(image, 90, turbojpeg::Subsamp::Sub2x1).unwrap().to_vec()
    }

    /// A burst faster than the workers: the tap never blocks, every frame is
    /// either published (in order, identical to a direct undistortion) or
    /// counted as dropped; corrupt and oversized frames are counted too.
    #[test]
    fn calib_pool_publishes_or_counts_every_frame() {
        let (w, h) = (320usize, 240usize);
        let cam = camera(w as u32, h as u32);
        let (k, d) = (cam.intrinsics, cam.distortion);
        let cams = vec![PoolCamera::new("cam0", 0, &k, &d, k.matrix()), PoolCamera::new("cam1", 1, &k, &d, k.matrix())];
        let (sink, images) = VecSink::factory();
        let clock: Arc<dyn Clock> = Arc::new(SystemClock);
        let pool = UndistortPool::start(
            cams,
            PoolConfig { workers: 2, queue_depth: 2, max_jpeg_bytes: 64 * 1024, ..Default::default() },
            sink,
            clock.clone(),
        )
        .unwrap();
        let tap = pool.tap();
        let frames: Vec<Vec<u8>> = (0..4).map(|i| jpeg(w, h, i * 40)).collect();
        let n = 60u64;
        for seq in 0..n {
            for cam in 0..2u16 {
                let mut hd = FrameHeader::new(if cam == 0 { "cam0" } else { "cam1" }, cam);
                hd.sequence = seq;
                let data = &frames[(seq % 4) as usize];
                hd.payload_len = data.len() as u32;
                tap.frame(&hd, data);
            }
        }
        let mut bad = FrameHeader::new("cam0", 0);
        bad.sequence = n;
        tap.frame(&bad, b"not a jpeg at all");
        tap.frame(&bad, &vec![0u8; 100 * 1024]);
        assert!(pool.drain(Duration::from_secs(20), &SystemClock));
        // A truncated JPEG (good header; sent after the drain so that no queued
        // frame makes room for it): decoded once, counted as undecodable, not as a fallback.
        bad.sequence = n + 1;
        tap.frame(&bad, &frames[0][..frames[0].len() / 2]);
        assert!(pool.drain(Duration::from_secs(20), &SystemClock));
        let st = pool.stop();
        let imgs = images.lock().unwrap();
        for c in &st.cameras {
            let extra = if c.id == "cam0" { 3 } else { 0 };
            assert_eq!(c.received, n + extra, "{c:?}");
            assert_eq!(
                c.processed + c.dropped_queue + c.dropped_oversize + c.decode_errors + c.sink_errors,
                c.received,
                "{c:?}"
            );
            let seqs: Vec<u64> =
                imgs.iter().filter(|(h, _)| h.camera_id[..4] == *c.id.as_bytes()).map(|(h, _)| h.sequence).collect();
            assert_eq!(seqs.len() as u64, c.processed);
            assert!(seqs.windows(2).all(|p| p[0] < p[1]), "in order");
            // Every frame missing between two images is counted in the later
            // image's `dropped_before` (the corrupt and oversized frames come last).
            let mine: Vec<&ImageHeaderAlias> =
                imgs.iter().filter(|(h, _)| h.camera_id[..4] == *c.id.as_bytes()).map(|(h, _)| h).collect();
            let gaps: u64 = seqs.windows(2).map(|p| p[1] - p[0] - 1).sum();
            let reported: u64 = mine.iter().skip(1).map(|h| h.dropped_before as u64).sum();
            assert_eq!(gaps, reported, "{c:?}");
            assert_eq!(
                mine.first().map(|h| h.dropped_before as u64),
                seqs.first().copied(),
                "drops before the first image"
            );
        }
        let c0 = &st.cameras[0];
        assert_eq!((c0.decode_errors, c0.dropped_oversize, c0.fused_fallbacks), (2, 1, 0), "{c0:?}");
        // Published images equal a direct undistortion of the same frame, in
        // the default output format (4:2:0).
        let mut u = Undistorter::with_chroma(&k, &d, k.matrix(), OutputChroma::default());
        let mut direct = vec![0u8; u.output_len(Subsampling::S422)];
        let (h0, p0) = &imgs[0];
        h0.validate().unwrap();
        u.process(&frames[(h0.sequence % 4) as usize], &mut direct).unwrap();
        assert_eq!(p0, &direct);
        assert_eq!(h0.pixel_format, u32::from_le_bytes(*b"YU12"));
        assert_eq!((h0.planes[1].width, h0.planes[1].height), (w as u32 / 2, h as u32 / 2));
        assert_eq!(h0.payload_len as usize, w * h * 3 / 2);
    }

    /// A camera set to 4:2:2 output publishes 4:2:2 images.
    #[test]
    fn calib_pool_publishes_the_configured_chroma() {
        let (w, h) = (160usize, 120usize);
        let cam = camera(w as u32, h as u32);
        let (k, d) = (cam.intrinsics, cam.distortion);
        let cams = vec![PoolCamera::new("cam0", 0, &k, &d, k.matrix()).with_chroma(OutputChroma::S422)];
        let (sink, images) = VecSink::factory();
        let clock: Arc<dyn Clock> = Arc::new(SystemClock);
        let pool = UndistortPool::start(cams, PoolConfig::default(), sink, clock).unwrap();
        let frame = jpeg(w, h, 7);
        let mut hd = FrameHeader::new("cam0", 0);
        hd.payload_len = frame.len() as u32;
        pool.tap().frame(&hd, &frame);
        assert!(pool.drain(Duration::from_secs(20), &SystemClock));
        let st = pool.stop();
        assert_eq!(st.cameras[0].processed, 1, "{st:?}");
        let imgs = images.lock().unwrap();
        let (h0, p0) = &imgs[0];
        h0.validate().unwrap();
        assert_eq!(h0.pixel_format, u32::from_le_bytes(*b"422P"));
        let mut u = Undistorter::with_chroma(&k, &d, k.matrix(), OutputChroma::S422);
        let mut direct = vec![0u8; u.output_len(Subsampling::S422)];
        u.process(&frame, &mut direct).unwrap();
        assert_eq!(p0, &direct);
        assert_eq!(p0.len(), w * h * 2);
    }
}

/// `gaitctl calibrate synthetic` on the shipped rig (seven 1080p cameras at
/// 0.2 to 1.0 m): intrinsics from rendered boards, then the extrinsics from
/// the floor board and the upright boards; every camera's pose within 10 mm
/// and 0.2 degrees of the truth (measured: 1.8-6.9 mm, 0.04-0.13 deg).
#[test]
fn the_shipped_rig_calibrates_its_extrinsics_from_rendered_boards() {
    let p = Path::new(env!("CARGO_MANIFEST_DIR")).join("firmware-config/synthetic.toml");
    let rig = gaitrig::config::load(&p).unwrap();
    let mut cal = gaitrig::calib::synthetic::calibrate_rig(&rig, 12, "2026-12-21T00:00:00Z").unwrap();
    let r = gaitrig::calib::synthetic::calibrate_rig_extrinsics(&rig, &mut cal, "2026-12-21T00:00:00Z").unwrap();
    assert!(r.rms_px < 1.0, "reprojection RMS {} px", r.rms_px);
    assert_eq!(r.cameras.len(), 7);
    for (c, cfg) in r.cameras.iter().zip(&rig.cameras) {
        let truth = gaitrig::source::synthetic::camera_model(&rig, cfg).pose;
        let dpos = (c.pose.center() - truth.center()).norm();
        let drot = (c.pose.rotation * truth.rotation.inverse()).angle().to_degrees();
        eprintln!("{}: {:.1} mm, {:.3} deg off the truth over {} views", c.id, dpos * 1e3, drot, c.views);
        assert!(dpos < 0.010 && drot < 0.2, "{}: {:.1} mm, {drot:.3} deg", c.id, dpos * 1e3);
        assert!(cal.camera(&c.id).unwrap().extrinsics.is_some(), "{}", c.id);
    }
}
