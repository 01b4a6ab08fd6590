//! Extrinsic calibration: camera poses in a world frame tied to the floor.
//!
//! A board lying face up on the floor or treadmill in placement 0 defines the
//! world: z up, floor z = 0, x along the board's x axis (lay it along the
//! walking direction), origin at the board's corner-grid centre plus an
//! optional `origin` offset. Board frame z points into the board, so the
//! board-to-world rotation is `diag(1, -1, -1)`.
//!
//! Each camera's pose comes from `solvePnP` on a placement it sees; further
//! placements (their poses unknown) chain cameras that do not see placement 0.
//! A joint refinement (Levenberg-Marquardt over all camera poses and the
//! poses of placements 1..) then minimises the reprojection error of every
//! corner in every view, with the intrinsics fixed. ChArUco boards give
//! unambiguous corner ids; a chessboard is only unambiguous up to a
//! half-turn, so with a chessboard every camera must see placement 0 and the
//! half-turn is resolved by the configured rig layout.
//!
//! ```
//! use gaitrig_calib::extrinsics::floor_board_to_world;
//! use gaitrig_calib::board::BoardSpec;
//! use nalgebra::{Point3, Vector2};
//! let spec: BoardSpec = "charuco:7x5:0.1:0.075:DICT_4X4_50".parse().unwrap();
//! let t = floor_board_to_world(&spec, Vector2::zeros());
//! let c = spec.center();
//! let p = t * Point3::new(c.x, c.y, 0.0);
//! assert!(p.coords.norm() < 1e-12); // the grid centre is the world origin
//! ```

use std::collections::BTreeMap;

use nalgebra::{
    DMatrix, DVector, Isometry3, Matrix3, Point3, Rotation3, Translation3, UnitQuaternion, Vector2, Vector3,
};
use opencv::core::{Mat, Point2f, Vector};
use opencv::prelude::*;

use crate::board::{BoardSpec, object_points};
use crate::detect::Detection;
use gaitrig_core::camera::{CameraModel, CameraPose, Distortion, Intrinsics};

/// Errors of extrinsic calibration.
#[derive(Debug, thiserror::Error)]
pub enum ExtrinsicsError {
    /// Placement 0 (the world) is seen by no camera.
    #[error("no camera sees the board in placement 0, which defines the world frame")]
    NoReference,
    /// Cameras that cannot be tied to the world.
    #[error(
        "cameras {cameras:?} see no board placement that is tied to the world frame; add a placement both they and a posed camera see"
    )]
    Unconnected {
        /// Camera ids.
        cameras: Vec<String>,
    },
    /// Too few corners.
    #[error("camera {camera} placement {placement}: {corners} corners, at least 6 are needed")]
    TooFewCorners {
        /// Camera.
        camera: String,
        /// Placement.
        placement: usize,
        /// Corners seen.
        corners: usize,
    },
    /// Chessboard seen only in later placements.
    #[error(
        "camera {camera} sees the chessboard only in placement {placement}; a chessboard is ambiguous by a half-turn, use a ChArUco board for several placements"
    )]
    AmbiguousChessboard {
        /// Camera.
        camera: String,
        /// Placement.
        placement: usize,
    },
    /// OpenCV failed.
    #[error("camera {camera}: OpenCV solvePnP: {source}")]
    OpenCv {
        /// Camera.
        camera: String,
        /// Error.
        source: opencv::Error,
    },
}

/// A camera to pose: intrinsics and distortion (from the intrinsic calibration).
#[derive(Debug, Clone)]
pub struct ExtrinsicCamera {
    /// Camera id.
    pub id: String,
    /// Intrinsics.
    pub intrinsics: Intrinsics,
    /// Distortion.
    pub distortion: Distortion,
    /// Where the rig configuration says it is (world), if known.
    pub configured_position: Option<Point3<f64>>,
}

/// One camera's result.
#[derive(Debug, Clone)]
pub struct CameraExtrinsics {
    /// Camera id.
    pub id: String,
    /// World-to-camera pose.
    pub pose: CameraPose,
    /// Reprojection RMS over all its views after refinement, px.
    pub rms_px: f64,
    /// Views (placements) it saw.
    pub views: usize,
    /// Distance between the calibrated and the configured position, m.
    pub offset_from_configured_m: Option<f64>,
}

/// The result of an extrinsic calibration.
#[derive(Debug, Clone)]
pub struct ExtrinsicResult {
    /// Per camera, in input order.
    pub cameras: Vec<CameraExtrinsics>,
    /// Board-to-world poses of each placement (0 is the reference).
    pub placements: Vec<Isometry3<f64>>,
    /// Overall RMS before refinement, px.
    pub initial_rms_px: f64,
    /// Overall RMS after, px.
    pub rms_px: f64,
}

/// Board-to-world transform of a board lying face up on the floor; see the module docs.
pub fn floor_board_to_world(spec: &BoardSpec, origin: Vector2<f64>) -> Isometry3<f64> {
    let r = Rotation3::from_matrix_unchecked(Matrix3::new(1.0, 0.0, 0.0, 0.0, -1.0, 0.0, 0.0, 0.0, -1.0));
    let c = spec.center();
    let t = Vector3::new(origin.x, origin.y, 0.0) - r * Vector3::new(c.x, c.y, 0.0);
    Isometry3::from_parts(Translation3::from(t), UnitQuaternion::from_rotation_matrix(&r))
}

fn k_mat(k: &Intrinsics) -> Result<Mat, opencv::Error> {
    Mat::from_slice_2d(&[[k.fx, 0.0, k.cx], [0.0, k.fy, k.cy], [0.0, 0.0, 1.0]])
}

/// Board-to-camera pose from one detection.
fn pnp(cam: &ExtrinsicCamera, spec: &BoardSpec, det: &Detection) -> Result<Isometry3<f64>, opencv::Error> {
    let obj = object_points(spec, &det.ids);
    let img: Vector<Point2f> = det.points.iter().map(|&(x, y)| Point2f::new(x as f32, y as f32)).collect();
    let darr = cam.distortion.as_array();
    let d = Mat::from_slice(&darr)?;
    let (mut rv, mut tv) = (Mat::default(), Mat::default());
    opencv::calib3d::solve_pnp(
        &obj,
        &img,
        &k_mat(&cam.intrinsics)?,
        &d,
        &mut rv,
        &mut tv,
        false,
        opencv::calib3d::SOLVEPNP_IPPE,
    )?;
    opencv::calib3d::solve_pnp_refine_lm_def(&obj, &img, &k_mat(&cam.intrinsics)?, &d, &mut rv, &mut tv)?;
    let r = Vector3::new(*rv.at::<f64>(0)?, *rv.at::<f64>(1)?, *rv.at::<f64>(2)?);
    let t = Vector3::new(*tv.at::<f64>(0)?, *tv.at::<f64>(1)?, *tv.at::<f64>(2)?);
    Ok(Isometry3::from_parts(Translation3::from(t), UnitQuaternion::from_scaled_axis(r)))
}

fn pose_of(iso: &Isometry3<f64>) -> CameraPose {
    CameraPose { rotation: iso.rotation.to_rotation_matrix(), translation: iso.translation.vector }
}

fn perturb(iso: &Isometry3<f64>, d: &[f64]) -> Isometry3<f64> {
    let dr = UnitQuaternion::from_scaled_axis(Vector3::new(d[0], d[1], d[2]));
    Isometry3::from_parts(
        Translation3::from(iso.translation.vector + Vector3::new(d[3], d[4], d[5])),
        dr * iso.rotation,
    )
}

struct Problem<'a> {
    cams: &'a [ExtrinsicCamera],
    corners: Vec<Point3<f64>>,
    /// (camera, placement, ids, points)
    obs: Vec<(usize, usize, &'a Detection)>,
}

impl Problem<'_> {
    fn residuals(&self, cam_poses: &[Isometry3<f64>], placements: &[Isometry3<f64>], out: &mut Vec<f64>) {
        out.clear();
        for &(c, p, det) in &self.obs {
            let model = CameraModel {
                intrinsics: self.cams[c].intrinsics,
                distortion: self.cams[c].distortion,
                pose: pose_of(&cam_poses[c]),
            };
            for (id, &(x, y)) in det.ids.iter().zip(&det.points) {
                let Some(bp) = self.corners.get(*id as usize) else {
                    continue;
                };
                match model.project(&(placements[p] * bp)) {
                    Some((u, v)) => {
                        out.push(u - x);
                        out.push(v - y);
                    }
                    None => {
                        out.push(1e3);
                        out.push(1e3);
                    }
                }
            }
        }
    }
}

fn rms(r: &[f64]) -> f64 {
    if r.is_empty() {
        return 0.0;
    }
    (r.iter().map(|v| v * v).sum::<f64>() / (r.len() / 2) as f64).sqrt()
}

/// Calibrates camera poses from detections: `views[p][c]` is camera `c`'s
/// detection of placement `p` (if it saw it). `origin` shifts the world
/// origin from the grid centre of placement 0 (world x, y, m).
pub fn calibrate(
    spec: &BoardSpec,
    cams: &[ExtrinsicCamera],
    views: &[Vec<Option<Detection>>],
    origin: Vector2<f64>,
) -> Result<ExtrinsicResult, ExtrinsicsError> {
    let chess = matches!(spec, BoardSpec::Chessboard { .. });
    let n_corners = spec.corner_count() as u32;
    // Resolve the chessboard half-turn by the configured layout; check corner counts.
    let mut views: Vec<Vec<Option<Detection>>> = views.to_vec();
    let w0 = floor_board_to_world(spec, origin);
    for (p, row) in views.iter_mut().enumerate() {
        for (c, det) in row.iter_mut().enumerate() {
            let Some(d) = det else { continue };
            let Some(cam) = cams.get(c) else { continue };
            if d.ids.len() < 6 {
                return Err(ExtrinsicsError::TooFewCorners {
                    camera: cam.id.clone(),
                    placement: p,
                    corners: d.ids.len(),
                });
            }
            if chess {
                if p != 0 {
                    return Err(ExtrinsicsError::AmbiguousChessboard { camera: cam.id.clone(), placement: p });
                }
                if let Some(conf) = cam.configured_position {
                    let cv = |e| ExtrinsicsError::OpenCv { camera: cam.id.clone(), source: e };
                    let a = pnp(cam, spec, d).map_err(cv)?;
                    let flipped =
                        Detection { ids: d.ids.iter().map(|i| n_corners - 1 - i).collect(), points: d.points.clone() };
                    let b = pnp(cam, spec, &flipped).map_err(cv)?;
                    let centre = |bc: &Isometry3<f64>| (w0 * bc.inverse()).translation.vector;
                    if (centre(&b) - conf.coords).norm() < (centre(&a) - conf.coords).norm() {
                        *d = flipped;
                    }
                }
            }
        }
    }
    let np = views.len();
    let nc = cams.len();
    let mut board_cam: BTreeMap<(usize, usize), Isometry3<f64>> = BTreeMap::new();
    for (p, row) in views.iter().enumerate() {
        for (c, det) in row.iter().enumerate().take(nc) {
            if let Some(d) = det {
                let cam = &cams[c];
                let iso =
                    pnp(cam, spec, d).map_err(|e| ExtrinsicsError::OpenCv { camera: cam.id.clone(), source: e })?;
                board_cam.insert((c, p), iso);
            }
        }
    }
    // Chain poses outward from placement 0.
    let mut cam_w: Vec<Option<Isometry3<f64>>> = vec![None; nc];
    let mut place_w: Vec<Option<Isometry3<f64>>> = vec![None; np];
    if np == 0 {
        return Err(ExtrinsicsError::NoReference);
    }
    place_w[0] = Some(w0);
    loop {
        let mut changed = false;
        for (&(c, p), bc) in &board_cam {
            match (cam_w[c], place_w[p]) {
                (None, Some(wb)) => {
                    // X_c = bc X_b, X_w = wb X_b -> camera-from-world = bc * wb^-1
                    cam_w[c] = Some(bc * wb.inverse());
                    changed = true;
                }
                (Some(cw), None) => {
                    place_w[p] = Some(cw.inverse() * bc);
                    changed = true;
                }
                _ => {}
            }
        }
        if !changed {
            break;
        }
    }
    if place_w[0].is_some() && !board_cam.keys().any(|&(_, p)| p == 0) {
        return Err(ExtrinsicsError::NoReference);
    }
    let missing: Vec<String> =
        cams.iter().zip(&cam_w).filter(|(_, p)| p.is_none()).map(|(c, _)| c.id.clone()).collect();
    if !missing.is_empty() {
        return Err(ExtrinsicsError::Unconnected { cameras: missing });
    }
    let mut cp: Vec<Isometry3<f64>> = cam_w.iter().map(|p| p.unwrap_or_else(Isometry3::identity)).collect();
    let mut pp: Vec<Isometry3<f64>> = place_w.iter().map(|p| p.unwrap_or(w0)).collect();
    let obs: Vec<(usize, usize, &Detection)> = views
        .iter()
        .enumerate()
        .flat_map(|(p, row)| row.iter().enumerate().filter_map(move |(c, d)| d.as_ref().map(|d| (c, p, d))))
        .filter(|&(c, _, _)| c < nc)
        .collect();
    let prob = Problem { cams, corners: spec.corner_points(), obs };
    let mut r = Vec::new();
    prob.residuals(&cp, &pp, &mut r);
    let initial = rms(&r);
    // Levenberg-Marquardt with a numeric Jacobian; placement 0 stays fixed (it is the world).
    let free_places: Vec<usize> = (1..np).filter(|&p| place_w[p].is_some()).collect();
    let n = 6 * (nc + free_places.len());
    let mut lambda = 1e-3;
    let mut cost: f64 = r.iter().map(|v| v * v).sum();
    let apply = |cp: &[Isometry3<f64>], pp: &[Isometry3<f64>], d: &DVector<f64>| {
        let mut cp2 = cp.to_vec();
        let mut pp2 = pp.to_vec();
        for (i, c) in cp2.iter_mut().enumerate() {
            *c = perturb(c, &d.as_slice()[6 * i..6 * i + 6]);
        }
        for (j, &p) in free_places.iter().enumerate() {
            let o = 6 * (nc + j);
            pp2[p] = perturb(&pp2[p], &d.as_slice()[o..o + 6]);
        }
        (cp2, pp2)
    };
    for _ in 0..50 {
        let m = r.len();
        let mut jac = DMatrix::<f64>::zeros(m, n);
        let h = 1e-6;
        let mut rp = Vec::new();
        let mut rm = Vec::new();
        for k in 0..n {
            let mut d = DVector::zeros(n);
            d[k] = h;
            let (a, b) = apply(&cp, &pp, &d);
            prob.residuals(&a, &b, &mut rp);
            d[k] = -h;
            let (a, b) = apply(&cp, &pp, &d);
            prob.residuals(&a, &b, &mut rm);
            for i in 0..m.min(rp.len()).min(rm.len()) {
                jac[(i, k)] = (rp[i] - rm[i]) / (2.0 * h);
            }
        }
        let rv = DVector::from_vec(r.clone());
        let jtj = jac.transpose() * &jac;
        let jtr = jac.transpose() * &rv;
        let mut improved = false;
        for _ in 0..10 {
            let mut a = jtj.clone();
            for i in 0..n {
                a[(i, i)] *= 1.0 + lambda;
                a[(i, i)] += 1e-12;
            }
            let Some(step) = a.lu().solve(&(-&jtr)) else {
                break;
            };
            let (c2, p2) = apply(&cp, &pp, &step);
            let mut r2 = Vec::new();
            prob.residuals(&c2, &p2, &mut r2);
            let cost2: f64 = r2.iter().map(|v| v * v).sum();
            if cost2 < cost {
                let rel = (cost - cost2) / cost.max(1e-300);
                cp = c2;
                pp = p2;
                r = r2;
                cost = cost2;
                lambda = (lambda * 0.3).max(1e-9);
                improved = rel > 1e-12;
                break;
            }
            lambda *= 10.0;
        }
        if !improved {
            break;
        }
    }
    let final_rms = rms(&r);
    // Per-camera RMS.
    let mut cameras = Vec::new();
    for (c, cam) in cams.iter().enumerate() {
        let sub = Problem {
            cams,
            corners: prob.corners.clone(),
            obs: prob.obs.iter().filter(|o| o.0 == c).copied().collect(),
        };
        let mut rc = Vec::new();
        sub.residuals(&cp, &pp, &mut rc);
        let pose = pose_of(&cp[c]);
        cameras.push(CameraExtrinsics {
            id: cam.id.clone(),
            pose,
            rms_px: rms(&rc),
            views: sub.obs.len(),
            offset_from_configured_m: cam.configured_position.map(|q| (pose.center() - q).norm()),
        });
    }
    Ok(ExtrinsicResult { cameras, placements: pp, initial_rms_px: initial, rms_px: final_rms })
}
