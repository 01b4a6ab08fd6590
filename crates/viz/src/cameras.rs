//! The rig's cameras as the 3D exports show them: a [`CameraModel`] per
//! camera, and where its lens and pose came from.
//!
//! Lens (intrinsics and distortion), first found: the calibration file given
//! to the stage, the calibration the recording carries
//! (`/cam/<id>/calibration`), the synthetic rig's model (`synthetic`, from
//! the caller), else the camera is left out (named in the notes). Pose: the
//! calibration file's extrinsics, else the camera's nominal place on the rig
//! (`angle_deg`, `height_m`, `radius_m` aimed at the rig's `aim_height_m`,
//! [`CameraPose::on_rig`]), which the synthetic rig renders with exactly.
//!
//! ```
//! use gaitrig_viz::cameras::{view_cameras, LensSource, PoseSource};
//! use gaitrig_core::camera::{Distortion, Intrinsics};
//! let text = include_str!(concat!(env!("CARGO_MANIFEST_DIR"), "/../../firmware-config/synthetic.toml"));
//! let rig = gaitrig_core::config::parse(text, "synthetic.toml".as_ref()).unwrap();
//! let k = Intrinsics::from_hfov(320, 180, 70.0);
//! let recorded = vec![(rig.cameras[0].id.clone(), k, Distortion::default())];
//! let (cams, notes) = view_cameras(&rig, None, &recorded, |_| None);
//! assert_eq!(cams.len(), 1);
//! assert_eq!((cams[0].lens, cams[0].pose), (LensSource::Recording, PoseSource::RigNominal));
//! assert_eq!(notes.len(), rig.cameras.len() - 1); // the others have no lens
//! ```

use gaitrig_core::calibration::Calibration;
use gaitrig_core::camera::{CameraModel, CameraPose, Distortion, Intrinsics};
use gaitrig_core::config::{CameraConfig, RigConfig};
use gaitrig_record::proto;
use gaitrig_record::reader::{Recording, RecordingIndex};

/// Where a camera's intrinsics and distortion came from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum LensSource {
    /// The calibration file given to the stage.
    CalibrationFile,
    /// The calibration recorded with the frames.
    Recording,
    /// The synthetic rig's lens model.
    Synthetic,
}

/// Where a camera's pose came from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum PoseSource {
    /// The extrinsic calibration.
    Extrinsics,
    /// The camera's nominal place in the rig configuration.
    RigNominal,
}

/// One camera of the 3D views.
#[derive(Debug, Clone, PartialEq)]
pub struct ViewCamera {
    /// Camera id.
    pub id: String,
    /// Lens and pose.
    pub model: CameraModel,
    /// Where the lens came from.
    pub lens: LensSource,
    /// Where the pose came from.
    pub pose: PoseSource,
}

/// The cameras of `rig`, in its order (see the module docs). `recorded` holds
/// the recording's calibrations (camera id, intrinsics, distortion);
/// `synthetic` gives the synthetic rig's model of a camera, if it is one.
/// Returns the cameras and a note per camera left out.
pub fn view_cameras(
    rig: &RigConfig,
    calibration: Option<&Calibration>,
    recorded: &[(String, Intrinsics, Distortion)],
    synthetic: impl Fn(&CameraConfig) -> Option<CameraModel>,
) -> (Vec<ViewCamera>, Vec<String>) {
    let mut cams = Vec::new();
    let mut notes = Vec::new();
    for c in &rig.cameras {
        let file = calibration.and_then(|cal| cal.camera(&c.id));
        let synth = synthetic(c);
        let lens = if let Some(f) = file {
            Some((f.intrinsics(), f.distortion(), LensSource::CalibrationFile))
        } else if let Some((_, k, d)) = recorded.iter().rev().find(|(id, _, _)| id == &c.id) {
            Some((*k, *d, LensSource::Recording))
        } else {
            synth.map(|m| (m.intrinsics, m.distortion, LensSource::Synthetic))
        };
        let Some((intrinsics, distortion, lens)) = lens else {
            notes.push(format!("camera {}: no calibration and not synthetic, left out of the 3D views", c.id));
            continue;
        };
        let (pose, pose_src) = match file.and_then(|f| f.extrinsics.as_ref()) {
            Some(e) => (e.pose(), PoseSource::Extrinsics),
            None => {
                (CameraPose::on_rig(c.angle_deg, c.height_m, c.radius_m, rig.rig.aim_height_m), PoseSource::RigNominal)
            }
        };
        cams.push(ViewCamera {
            id: c.id.clone(),
            model: CameraModel { intrinsics, distortion, pose },
            lens,
            pose: pose_src,
        });
    }
    (cams, notes)
}

/// The calibrations a recording carries (`/cam/<id>/calibration`, OpenCV's
/// `plumb_bob` with K): per camera id of its tracks, each message in file
/// order, as (id, intrinsics, distortion). Messages that do not decode, or
/// have another distortion model, are skipped.
pub fn recorded_calibrations(rec: &Recording, index: &RecordingIndex) -> Vec<(String, Intrinsics, Distortion)> {
    use prost::Message as _;
    let mut out = Vec::new();
    for t in &index.cameras {
        let topic = gaitrig_record::calibration_topic(&t.id);
        for m in index.messages_on(&topic) {
            let Ok(c) = proto::CameraCalibration::decode(rec.message_bytes(m)) else { continue };
            if c.k.len() != 9 || c.distortion_model != "plumb_bob" || c.d.len() != 5 {
                continue;
            }
            let k = Intrinsics { width: c.width, height: c.height, fx: c.k[0], fy: c.k[4], cx: c.k[2], cy: c.k[5] };
            let d = Distortion { k1: c.d[0], k2: c.d[1], p1: c.d[2], p2: c.d[3], k3: c.d[4] };
            out.push((t.id.clone(), k, d));
        }
    }
    out
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;
    use gaitrig_core::calibration::{CameraCalibration, Extrinsics};

    #[test]
    fn the_calibration_file_wins_and_its_extrinsics_give_the_pose() {
        let text = include_str!("../../../firmware-config/synthetic.toml");
        let rig = gaitrig_core::config::parse(text, "synthetic.toml".as_ref()).unwrap();
        let id = rig.cameras[1].id.clone();
        let k = Intrinsics::from_hfov(640, 360, 60.0);
        let mut cal = Calibration::default();
        let mut cc = CameraCalibration::new(&id, &k, &Distortion::default(), 0.1, 10, "");
        let pose = CameraPose::look_at(nalgebra::Point3::new(1.0, 2.0, 1.5), nalgebra::Point3::new(0.0, 0.0, 1.0));
        cc.extrinsics = Some(Extrinsics::from_pose(&pose, 0.2, ""));
        cal.upsert(cc);
        let recorded = vec![(id.clone(), Intrinsics::from_hfov(320, 180, 70.0), Distortion::default())];
        let synth = |c: &CameraConfig| {
            Some(CameraModel {
                intrinsics: Intrinsics::from_hfov(c.mode.width, c.mode.height, 70.0),
                distortion: Distortion::default(),
                pose: CameraPose::on_rig(0.0, 1.0, 2.0, 1.0),
            })
        };
        let (cams, notes) = view_cameras(&rig, Some(&cal), &recorded, synth);
        assert!(notes.is_empty());
        assert_eq!(cams.len(), rig.cameras.len());
        let c = &cams[1];
        assert_eq!((c.lens, c.pose), (LensSource::CalibrationFile, PoseSource::Extrinsics));
        assert_eq!(c.model.intrinsics, k);
        assert!((c.model.pose.center() - pose.center()).norm() < 1e-9);
        assert_eq!((cams[0].lens, cams[0].pose), (LensSource::Synthetic, PoseSource::RigNominal));
    }
}
