//! Calibrating the synthetic rig: every simulated camera sees a chessboard in
//! known poses through its known lens ([`crate::board_render`]), and
//! the views go through the same detection, selection and OpenCV
//! calibration as real images. `gaitctl calibrate synthetic` and the demo
//! use it; the result can be compared with the truth in
//! [`gaitrig_sim::synthetic::camera_model`].
//!
//! The extrinsics ([`calibrate_rig_extrinsics`]) are found as a lab would
//! find them with [`crate::extrinsics`]: a large ChArUco board
//! ([`SYNTHETIC_EXTRINSIC_BOARD`]) lies on the floor at the treadmill's
//! centre, its x along the walking direction (placement 0, the world
//! frame), and then stands upright at the same spot facing each camera and
//! each gap between neighbours in turn (the placements that tie the low
//! cameras, which see the floor board too obliquely, to the others). Each
//! placement is rendered only for the cameras it faces (within 60 degrees;
//! the others would see its back), detected, and the poses solved with the
//! calibrated intrinsics, not the true ones.

use nalgebra::{Isometry3, Matrix3, Point3, Rotation3, Translation3, UnitQuaternion, Vector2, Vector3};
use rayon::prelude::*;

use crate::board::{BoardPattern, BoardSpec};
use crate::board_render::{LensRays, render_board};
use crate::board_render::{RenderOptions, render_calibration_set};
use crate::detect::{Detector, sharpness};
use crate::extrinsics::{self, ExtrinsicCamera, ExtrinsicResult, floor_board_to_world};
use crate::intrinsics::{self, IntrinsicOptions, View, ViewSelector, view_geometry};
use gaitrig_core::calibration::Extrinsics;
use gaitrig_core::calibration::{Calibration, CameraCalibration};
use gaitrig_core::camera::CameraPose;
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
    /// Extrinsic calibration.
    #[error(transparent)]
    Extrinsics(#[from] extrinsics::ExtrinsicsError),
    /// A camera has no intrinsics to pose it with.
    #[error("camera {0} has no intrinsics: calibrate them first")]
    NoIntrinsics(String),
}

/// The board the synthetic calibration uses.
pub const SYNTHETIC_BOARD: &str = "chessboard:9x6:0.025";

/// The board of the synthetic extrinsic calibration: 8 x 6 squares of 16 cm
/// (1.28 m x 0.96 m), ArUco markers of 12 cm.
pub const SYNTHETIC_EXTRINSIC_BOARD: &str = "charuco:8x6:0.16:0.12:DICT_4X4_50";

/// Height of the upright board's centre, m.
const UPRIGHT_CENTRE_M: f64 = 0.9;

/// An upright board at the world origin whose face looks towards `angle_deg`
/// (0 = +x), its centre `UPRIGHT_CENTRE_M` high: board x horizontal, board y
/// down, board z (into the board) away from the cameras it faces.
fn upright_board(spec: &BoardSpec, angle_deg: f64) -> Isometry3<f64> {
    let a = angle_deg.to_radians();
    let n = Vector3::new(a.cos(), a.sin(), 0.0);
    let yb = -Vector3::z();
    let zb = -n;
    let xb = yb.cross(&zb);
    let r = Rotation3::from_matrix_unchecked(Matrix3::from_columns(&[xb, yb, zb]));
    let c = spec.center();
    let t = Vector3::new(0.0, 0.0, UPRIGHT_CENTRE_M) - r * Vector3::new(c.x, c.y, 0.0);
    Isometry3::from_parts(Translation3::from(t), UnitQuaternion::from_rotation_matrix(&r))
}

/// The placements of the synthetic extrinsic calibration: the floor board,
/// then upright boards facing each camera and each gap between neighbours.
pub fn extrinsic_placements(rig: &RigConfig, spec: &BoardSpec) -> Vec<Isometry3<f64>> {
    let mut angles: Vec<f64> = rig.cameras.iter().map(|c| c.angle_deg.rem_euclid(360.0)).collect();
    angles.sort_by(f64::total_cmp);
    angles.dedup_by(|a, b| (*a - *b).abs() < 1e-6);
    let mut facing = Vec::new();
    for (i, &a) in angles.iter().enumerate() {
        facing.push(a);
        let next = angles.get(i + 1).copied().unwrap_or(angles[0] + 360.0);
        if next - a > 40.0 {
            facing.push((a + next) / 2.0);
        }
    }
    let mut out = vec![floor_board_to_world(spec, Vector2::zeros())];
    out.extend(facing.into_iter().map(|a| upright_board(spec, a)));
    out
}

/// Calibrates the extrinsics of every camera of a synthetic rig that has
/// intrinsics in `cal` (see the module docs), and writes them into `cal`.
pub fn calibrate_rig_extrinsics(
    rig: &RigConfig,
    cal: &mut Calibration,
    date: &str,
) -> Result<ExtrinsicResult, SyntheticCalibError> {
    let spec: BoardSpec = SYNTHETIC_EXTRINSIC_BOARD.parse()?;
    let pattern = BoardPattern::new(&spec)?;
    let placements = extrinsic_placements(rig, &spec);
    let mut cams = Vec::new();
    let mut truths = Vec::new();
    for c in &rig.cameras {
        let k = cal.camera(&c.id).ok_or_else(|| SyntheticCalibError::NoIntrinsics(c.id.clone()))?;
        let pos = CameraPose::on_rig(c.angle_deg, c.height_m, c.radius_m, rig.rig.aim_height_m).center();
        cams.push(ExtrinsicCamera {
            id: c.id.clone(),
            intrinsics: k.intrinsics(),
            distortion: k.distortion(),
            configured_position: Some(pos),
        });
        truths.push(gaitrig_sim::synthetic::camera_model(rig, c));
    }
    let opts = RenderOptions { supersample: 2, noise_sigma: 1.0, seed: rig.synthetic.seed, ..Default::default() };
    // Per camera, the placements it faces, rendered and detected.
    let per_camera: Vec<Vec<Option<crate::detect::Detection>>> = truths
        .par_iter()
        .enumerate()
        .map(|(ci, model)| {
            let det = Detector::new(&spec)?;
            let rays = LensRays::new(model);
            let centre = model.pose.center();
            placements
                .iter()
                .enumerate()
                .map(|(p, place)| {
                    // The board's face normal (towards the side it is seen from) is -z of the board.
                    let normal = place.rotation * -Vector3::z();
                    let to_cam = centre - Point3::from(place.translation.vector);
                    // Every camera above the floor sees the floor board's
                    // face, however obliquely: the detector decides.
                    let min_cos = if p == 0 { 0.0 } else { 0.5 };
                    if normal.dot(&to_cam.normalize()) <= min_cos {
                        return Ok(None);
                    }
                    let o = RenderOptions { seed: opts.seed ^ ((p * 16 + ci) as u64), ..opts };
                    let img = render_board(model, &rays, &pattern, place, &o);
                    det.detect(&img).map_err(SyntheticCalibError::from)
                })
                .collect::<Result<Vec<_>, _>>()
        })
        .collect::<Result<Vec<_>, _>>()?;
    let views: Vec<Vec<Option<crate::detect::Detection>>> =
        (0..placements.len()).map(|p| per_camera.iter().map(|c| c[p].clone()).collect()).collect();
    for (p, row) in views.iter().enumerate() {
        let seen: Vec<&str> = row.iter().zip(&cams).filter(|(d, _)| d.is_some()).map(|(_, c)| c.id.as_str()).collect();
        tracing::info!(placement = p, cameras = ?seen, "synthetic extrinsic board placement");
    }
    let r = extrinsics::calibrate(&spec, &cams, &views, Vector2::zeros())?;
    for c in &r.cameras {
        if let Some(entry) = cal.cameras.iter_mut().find(|k| k.id == c.id) {
            entry.extrinsics = Some(Extrinsics::from_pose(&c.pose, c.rms_px, date));
        }
    }
    Ok(r)
}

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
